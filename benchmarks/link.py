"""Link benchmark: frame encoding and stream-decoding throughput (``fishlab.hardware.link``).

Prints, side by side with what the link needs (one 23-byte command per t_s = 1 s, 42-byte status
frames at 4 Hz and a 41-byte limits frame at 1 Hz back, 8 bytes more each when authenticated;
an XBee at 9600 baud = 960 bytes/s at most), the decoder's throughput on uniform random bytes
(the 10^6-byte fault test), on a stream of valid frames in random chunks, and on frames
separated by garbage, each in the plain and the authenticated mode (every frame's keyed
BLAKE2s MAC checked); plus the encoder's rate and the emulator's plant speed (simulated s per
wall s).

Run: ``python benchmarks/link.py``. Timings on a loaded shared machine are pessimistic.
"""

from __future__ import annotations

import math
import os
import time

import numpy as np

from fishlab.hardware.emulator import RobotEmulator, SimClock
from fishlab.hardware.firmware import TEST_KEY
from fishlab.hardware.link import Command, FrameDecoder, encode_command

XBEE_BYTES_PER_S = 9600 / 10  # 8N1 framing


def _chunks(data: bytes, rng, mean: int) -> list[bytes]:
    cuts = np.sort(rng.integers(0, len(data), max(1, len(data) // mean)))
    return [data[a:b] for a, b in zip(np.r_[0, cuts], np.r_[cuts, len(data)], strict=True)]


def _decode_rate(chunks, key=None) -> tuple[float, int]:
    dec = FrameDecoder(key=key)
    n = 0
    t0 = time.perf_counter()
    for c in chunks:
        n += len(dec.feed(c))
    dt = time.perf_counter() - t0
    return sum(map(len, chunks)) / dt, n


def main() -> None:
    rng = np.random.default_rng(0)
    amps = rng.uniform(0, 0.69, (20000, 2))
    zetas = rng.uniform(0.3, 3.5, 20000)
    cmds = [Command(seq=k, amp_right=float(a[0]), amp_left=float(a[1]), zeta=float(z))
            for k, (a, z) in enumerate(zip(amps, zetas, strict=True))]  # fmt: skip
    random = rng.integers(0, 256, 10**6, dtype=np.uint8).tobytes()
    print(f"{'stream':44s} {'mode':>14s} {'MB/s':>8s} {'x XBee 9600 baud':>17s} {'frames out':>11s}")
    for key, mode in ((None, "plain"), (TEST_KEY, "authenticated")):
        t0 = time.perf_counter()
        frames = [encode_command(c, key=key) for c in cmds]
        enc = len(frames) / (time.perf_counter() - t0)
        valid = b"".join(frames)
        gaps = [rng.integers(0, 256, int(rng.integers(0, 40)), dtype=np.uint8).tobytes() for _ in frames]
        noisy = b"".join(g + f for g, f in zip(gaps, frames, strict=True))
        for name, data, mean in (
            ("10^6 uniform random bytes, chunks ~50 B", random, 50),
            ("valid frames back to back, chunks ~7 B", valid, 7),
            ("valid frames + 0-39 garbage bytes, ~50 B", noisy, 50),
        ):
            rate, n = _decode_rate(_chunks(data, rng, mean), key)
            print(f"{name:44s} {mode:>14s} {rate / 1e6:8.2f} {rate / XBEE_BYTES_PER_S:17.0f} {n:11d}")
        print(f"encode_command ({mode}): {enc:,.0f} frames/s (needed: 1 per t_s = 1 s)")

    clock = SimClock()
    with RobotEmulator(clock=clock) as emu:
        fd = os.open(emu.port, os.O_WRONLY | os.O_NOCTTY)
        cmd = Command(seq=0, amp_right=math.radians(30), amp_left=math.radians(25), zeta=3.0)
        frame = encode_command(cmd)
        wall = 0.0
        try:
            for _ in range(200):  # 200 s, one command per second (re-arms the watchdog)
                os.write(fd, frame)
                emu.poll(timeout=0.1)
                t0 = time.perf_counter()
                clock.advance(1.0)
                emu.state()
                wall += time.perf_counter() - t0
        finally:
            os.close(fd)
    print(f"emulator plant: {200 / wall:,.0f} simulated s per wall s (real time needs 1)")

if __name__ == "__main__":
    main()
