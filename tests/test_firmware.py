"""The robot's firmware core: C unit tests and sanitizer fuzz (compiled here with the C compiler),
shared test vectors, differential tests C core vs the Python specification, fault tests through
FirmwareCore and the emulator, the live session's status-frame failsafe."""

import hashlib
import math
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fishlab.fins import fin_angle
from fishlab.hardware import firmware as fw
from fishlab.hardware.emulator import RobotEmulator, SimClock
from fishlab.hardware.link import (
    MAX_ENCODED_FRAME,
    TYPE_COMMAND,
    VERSION,
    Command,
    FrameDecoder,
    RobotLink,
    cobs_decode,
    cobs_encode,
    crc16_ccitt_false,
    encode_command,
    stop_command,
)
from fishlab.params import FinBeat

FIRMWARE = fw.FIRMWARE_DIR
CC = os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc")
needs_cc = pytest.mark.skipif(CC is None, reason="no C compiler (cc, gcc or $CC) on this machine")
WARN = ["-std=c99", "-pedantic", "-Wall", "-Wextra", "-Werror", "-Wshadow", "-Wstrict-prototypes",
        "-Wmissing-prototypes"]  # fmt: skip
CORE = [str(FIRMWARE / "core" / "fishcore.c")]
PORT = [str(FIRMWARE / p) for p in ("port/dspic30f6014/hal.c", "port/dspic30f6014/app.c", "hal/stub_sfr.c")]
INC = ["-I", str(FIRMWARE / "core"), "-I", str(FIRMWARE / "hal"), "-I", str(FIRMWARE / "port"),
       "-I", str(FIRMWARE / "port" / "dspic30f6014")]  # fmt: skip


def _compile(out: Path, sources, extra=()):
    cmd = [CC, *WARN, *extra, *INC, "-o", str(out), *sources, "-lm"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300, check=False)
    assert proc.returncode == 0, f"{' '.join(cmd)}\n{proc.stderr}"
    return out


def _run(cmd, timeout=600):
    proc = subprocess.run([str(c) for c in cmd], capture_output=True, text=True, timeout=timeout, check=False)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    last = proc.stdout.strip().splitlines()[-1]
    m = re.fullmatch(r"(\d+) passed, (\d+) failed", last)
    assert m and int(m.group(2)) == 0 and int(m.group(1)) > 0, last
    return proc.stdout


@pytest.fixture(scope="module")
def library(tmp_path_factory):
    """The C core's shared library: the one pip built, else compiled here."""
    path = fw.library_path()
    if path is not None:
        return path
    if CC is None:
        pytest.skip("the C core is not built and there is no C compiler")
    return fw.build_library(tmp_path_factory.mktemp("lib"))


# --- the C tests, run from here ------------------------------------------------------------
@needs_cc
def test_c_unit_tests_and_port_test_pass_with_warnings_as_errors(tmp_path):
    unit = _compile(tmp_path / "test_core", [str(FIRMWARE / "tests/test_core.c"), *CORE])
    out = _run([unit, FIRMWARE / "test_vectors"])
    assert "beat vectors: 153 samples" in out
    _run([_compile(tmp_path / "test_port", [str(FIRMWARE / "tests/test_port.c"), *CORE, *PORT])])
    # the authenticated build, provisioned with the test key the way a robot's key is
    _run([_compile(tmp_path / "test_port_auth", [str(FIRMWARE / "tests/test_port.c"), *CORE, *PORT],
                   _auth_build(tmp_path))])  # fmt: skip
    # the target's main.c (configuration bits, endless loop) compiles against the stub headers
    proc = subprocess.run([CC, *WARN, *INC, "-c", "-o", str(tmp_path / "main.o"),
                           str(FIRMWARE / "port/dspic30f6014/main.c")], capture_output=True, text=True,
                          check=False)  # fmt: skip
    assert proc.returncode == 0, proc.stderr


def _auth_build(tmp_path) -> list[str]:
    """Compiler flags of the authenticated port build: -DFISH_AUTHENTICATED and the folder of a
    robot_key.h written by ``--key-header`` from the test key (outside the repository)."""
    key = tmp_path / "test.key"
    if not key.exists():
        key.write_text(fw.TEST_KEY.hex() + "\n")
        key.chmod(0o600)
        assert fw.main(["--key-header", str(key), str(tmp_path / "keyinc" / "robot_key.h")]) == 0
    return ["-DFISH_AUTHENTICATED", "-I", str(tmp_path / "keyinc")]


def _sanitizers_work(tmp_path) -> bool:
    src = tmp_path / "probe.c"
    src.write_text("int main(void) { return 0; }\n")
    cmd = [CC, "-fsanitize=address,undefined", "-o", str(tmp_path / "probe"), str(src)]
    if subprocess.run(cmd, capture_output=True, check=False).returncode != 0:
        return False
    return subprocess.run([str(tmp_path / "probe")], capture_output=True, check=False).returncode == 0


@needs_cc
def test_c_tests_and_a_million_frame_fuzz_under_address_and_undefined_sanitizers(tmp_path):
    """``make sanitize``: unit tests and >= 10^6 fuzz frames (garbage, bit flips, truncations)
    under ASan + UBSan, any finding fatal (-fno-sanitize-recover)."""
    if not _sanitizers_work(tmp_path):
        pytest.skip("this compiler cannot build with -fsanitize=address,undefined")
    san = ["-O1", "-g", "-fsanitize=address,undefined", "-fno-omit-frame-pointer",
           "-fno-sanitize-recover=all"]  # fmt: skip
    unit = _compile(tmp_path / "t", [str(FIRMWARE / "tests/test_core.c"), *CORE], san)
    _run([unit, FIRMWARE / "test_vectors"])
    _run([_compile(tmp_path / "p", [str(FIRMWARE / "tests/test_port.c"), *CORE, *PORT], san)])
    _run([_compile(tmp_path / "pa", [str(FIRMWARE / "tests/test_port.c"), *CORE, *PORT],
                   [*san, *_auth_build(tmp_path)])])  # fmt: skip
    out = _run([_compile(tmp_path / "f", [str(FIRMWARE / "tests/fuzz_decoder.c"), *CORE], san), 1_000_000])
    modes = re.findall(r"fuzz \((plain|authenticated) mode\): (\d+) frames", out)
    assert [m for m, _ in modes] == ["plain", "authenticated"] and all(int(n) >= 10**6 for _, n in modes)
    plain, auth = (int(c) for c in re.findall(r"accepted by chance: (\d+)", out))
    assert plain <= 4 and auth == 0
    found = re.search(r"authentication: (\d+) forged, foreign-key, plain or cut frames, (\d+) decoded, "
                      r"(\d+) obeyed", out)
    forged, decoded, obeyed = (int(x) for x in found.groups())
    assert forged >= 50_000 and decoded == 0 and obeyed == 0  # measured: 100201 frames without the key


# --- shared vectors and constants ----------------------------------------------------------
def test_committed_vectors_equal_a_fresh_generation():
    fresh = fw.generate_vectors()
    names = ("crc", "cobs", "frames", "status", "beats", "limits", "blake2s", "key")
    assert set(fresh) == {*(f"test_vectors/{n}.txt" for n in names), "port/robot_limits.h"}
    for rel, text in fresh.items():
        assert (FIRMWARE / rel).read_text(encoding="utf-8") == text, f"{rel} is stale: --write-vectors"
    assert fw.main(["--check-vectors"]) == 0


def test_python_side_passes_the_vectors():
    vec = fw.generate_vectors()
    for line in vec["test_vectors/cobs.txt"].splitlines()[2:]:
        raw, enc = line.split()
        raw = b"" if raw == "-" else bytes.fromhex(raw)
        assert cobs_encode(raw).hex() == enc
    for line in vec["test_vectors/frames.txt"].splitlines():
        parts = line.split()
        if parts[0] == "frame":
            dec = FrameDecoder(statuses=False)
            (cmd,) = dec.feed(bytes.fromhex(parts[-1]))
            assert [cmd.epoch, cmd.seq, *cmd.counts()] == [int(p) for p in parts[2:9]]
        elif parts[0] == "aframe":
            dec = FrameDecoder(statuses=False, key=fw.TEST_KEY)
            (cmd,) = dec.feed(bytes.fromhex(parts[-1]))
            assert [cmd.epoch, cmd.seq, *cmd.counts()] == [int(p) for p in parts[2:9]]
            assert encode_command(cmd, key=fw.TEST_KEY).hex() == parts[-1]
            plain = FrameDecoder(statuses=False)
            assert plain.feed(bytes.fromhex(parts[-1])) == [] and plain.stats.unkeyed_mac == 1
        elif parts[0] in ("reject", "areject"):
            dec = FrameDecoder(statuses=False, key=fw.TEST_KEY if parts[0] == "areject" else None)
            assert dec.feed(bytes.fromhex(parts[2])) == [] and getattr(dec.stats, parts[1]) == 1, line
    kinds = [ln.split()[0] for ln in vec["test_vectors/frames.txt"].splitlines() if not ln.startswith("#")]
    assert kinds.count("aframe") >= 5 and kinds.count("areject") >= 8
    for line in vec["test_vectors/blake2s.txt"].splitlines()[2:]:
        key, size, data, digest = line.split()
        key, data = (b"" if x == "-" else bytes.fromhex(x) for x in (key, data))
        assert hashlib.blake2s(data, key=key, digest_size=int(size)).hexdigest() == digest
    assert vec["test_vectors/key.txt"].splitlines()[-1] == fw.TEST_KEY.hex() == bytes(range(32)).hex()
    for line in vec["test_vectors/status.txt"].splitlines():
        if line.startswith("status"):
            parts = line.split()
            frames = FrameDecoder(key=fw.TEST_KEY if parts[1] == "auth" else None).feed_frames(
                bytes.fromhex(parts[-1]))
            status = frames[0]
            fields = [status.epoch, status.seq, status.last_seq, status.auth_failures, status.fingerprint]
            assert fields == [int(parts[k]) for k in (2, 3, 4, 16, 17)]
            assert status.authenticated == (parts[1] == "auth")
            assert len(frames) == (2 if status.seq % 4 == 0 else 1)


def _defines():
    text = (FIRMWARE / "core" / "fishcore.h").read_text()
    return dict(re.findall(r"#define (FC_\w+) (\S+)", text))


def test_python_constants_match_the_c_header():
    d = _defines()
    assert float(d["FC_SERVO_SECONDS_PER_60DEG"].rstrip("f")) == fw.SERVO_SECONDS_PER_60DEG
    assert float(d["FC_SERVO_US_PER_RAD"].rstrip("f")) == pytest.approx(fw.SERVO_US_PER_RAD, rel=1e-15)
    assert float(d["FC_SERVO_CENTER_US"].rstrip("f")) == fw.SERVO_CENTER_US
    assert (float(d["FC_SERVO_PULSE_MIN_US"].rstrip("f")), float(d["FC_SERVO_PULSE_MAX_US"].rstrip("f"))) == \
        fw.SERVO_PULSE_RANGE_US  # fmt: skip
    assert int(d["FC_RX_BUF_LEN"].rstrip("u")) == MAX_ENCODED_FRAME
    assert int(d["FC_STATUS_PERIOD_US"].rstrip("u")) == 250_000
    assert int(d["FC_RETIRED_EPOCHS"].rstrip("u")) == 4
    assert int(d["FC_PWM_PERIOD_US"].rstrip("u")) * 1e-6 == fw.PWM_PERIOD
    assert fw.SERVO_RATE_MAX == pytest.approx(6.1599855, rel=1e-6)  # (pi/3)/0.17 s


# --- differential: C core vs the Python specification --------------------------------------
def _random_stream(rng, n_frames):
    """Frames (commands, stops; several epochs, replays, out-of-range values) mixed with
    garbage, truncations and bit flips."""
    epochs = [int(e) for e in rng.integers(0, 2**32, 3)]
    seq = {e: int(rng.integers(0, 65536)) for e in epochs}
    parts = []
    for _ in range(n_frames):
        e = epochs[int(rng.integers(0, 3))]
        seq[e] = (seq[e] + int(rng.integers(-2, 4))) & 0xFFFF
        r = rng.random()
        if r < 0.15:
            cmd = stop_command(seq[e], e)
        else:
            counts = [int(rng.integers(0, 7300)), int(rng.integers(0, 7300)), int(rng.integers(2500, 36000)),
                      7854 if rng.random() < 0.9 else int(rng.integers(1, 31415)),
                      1000 if rng.random() < 0.9 else int(rng.integers(40, 61000))]  # fmt: skip
            raw = bytes((VERSION, TYPE_COMMAND)) + e.to_bytes(4, "big") + seq[e].to_bytes(2, "big")
            raw += b"".join(c.to_bytes(2, "big") for c in counts)
            parts.append(b"\x00" + cobs_encode(raw + crc16_ccitt_false(raw).to_bytes(2, "big")) + b"\x00")
            continue
        parts.append(encode_command(cmd))
        k = rng.random()
        if k < 0.1:
            parts.append(rng.integers(0, 256, int(rng.integers(0, 60)), dtype=np.uint8).tobytes())
        elif k < 0.2:
            f = bytearray(parts.pop())
            f[int(rng.integers(0, len(f)))] ^= 1 << int(rng.integers(0, 8))
            parts.append(bytes(f))
        elif k < 0.25:
            f = parts.pop()
            parts.append(f[: int(rng.integers(1, len(f)))])
        elif k < 0.28:
            parts.append(bytes(rng.integers(1, 256, int(rng.integers(41, 120)), dtype=np.uint8)))
    return b"".join(parts)


def _chunks(rng, data):
    cuts = np.sort(rng.integers(0, len(data) + 1, int(rng.integers(0, 40))))
    return [data[a:b] for a, b in zip(np.r_[0, cuts], np.r_[cuts, len(data)], strict=True)]


def test_decoder_c_vs_python_on_random_and_structured_streams(library):
    rng = np.random.default_rng(20261215)
    streams = [_random_stream(rng, int(rng.integers(5, 80))) for _ in range(300)]
    streams += [rng.integers(0, 256, 5000, dtype=np.uint8).tobytes() for _ in range(20)]  # pure garbage
    frames = 0
    for data in streams:
        c, p = fw.CFrameDecoder(library), FrameDecoder(statuses=False)
        out_c, out_p = [], []
        for chunk in _chunks(rng, data):
            out_c += c.feed(chunk)
            out_p += p.feed(chunk)
        assert out_c == out_p
        sc, sp = c.stats, p.stats
        for key in ("bytes_in", "frames", "crc_errors", "malformed", "invalid", "discarded_bytes"):
            assert getattr(sc, key) == getattr(sp, key), key
        frames += len(out_p)
    assert frames > 10000  # measured: 11960 frames decoded (and 1290 dropped) from 379683 bytes


def test_robot_core_c_vs_python_obeys_the_same_frames_and_reports_the_same_state(library):
    rng = np.random.default_rng(7)
    obeyed = 0
    for _ in range(120):
        data = _random_stream(rng, int(rng.integers(5, 60)))
        c, p = fw.FirmwareCore(library=library), fw.FirmwareModel()
        for chunk in _chunks(rng, data):
            got_c, got_p = c.feed(chunk), p.feed(chunk)
            assert got_c == got_p
            obeyed += len(got_p)
            dt = int(rng.integers(0, 400_000))
            assert c.tick_us(dt) == p.tick_us(dt)  # status frames byte for byte
            assert c.status() == p.status()
            assert np.allclose(c.servo_angles(), p.servo_angles(), atol=2e-5, rtol=0)
    assert obeyed > 500  # measured: 596 obeyed of 3742 decoded (the rest stale or beyond the limits)


def _signed_stream(rng, n_frames):
    """Authenticated traffic: frames signed with the test key (some with another key, some plain,
    some with a random MAC under a valid CRC), epochs moving ahead and back, garbage, bit flips."""
    other = bytes(range(1, 33))
    epoch = int(rng.integers(1, 2**31))
    seq, parts, signed = 0, [], set()
    for _ in range(n_frames):
        if rng.random() < 0.1:
            epoch = (epoch + int(rng.integers(-3, 4))) & 0xFFFFFFFF
        seq = (seq + int(rng.integers(-1, 3))) & 0xFFFF
        cmd = (stop_command(seq, epoch) if rng.random() < 0.15 else
               Command(seq=seq, amp_right=float(rng.uniform(0, 0.75)), amp_left=float(rng.uniform(0, 0.7)),
                       zeta=float(rng.uniform(0.25, 3.6)), epoch=epoch))  # fmt: skip
        r = rng.random()
        if r < 0.7:
            frame = encode_command(cmd, key=fw.TEST_KEY)
            signed.add(cmd.quantised())
        elif r < 0.8:
            frame = encode_command(cmd, key=other)
        elif r < 0.9:
            frame = encode_command(cmd)
        else:  # a random MAC, the CRC made valid
            raw = cobs_decode(encode_command(cmd, key=fw.TEST_KEY)[1:-1])[:-10] + rng.bytes(8)
            frame = b"\x00" + cobs_encode(raw + crc16_ccitt_false(raw).to_bytes(2, "big")) + b"\x00"
        if rng.random() < 0.1:
            f = bytearray(frame)
            f[int(rng.integers(0, len(f)))] ^= 1 << int(rng.integers(0, 8))
            frame = bytes(f)
        parts.append(frame)
        if rng.random() < 0.1:
            parts.append(rng.bytes(int(rng.integers(0, 60))))
    return b"".join(parts), signed


def test_c_and_python_agree_in_the_authenticated_mode(library):
    """Decoder and robot core with the test key, C against the Python specification, on signed,
    forged, foreign-key and plain frames: the same frames obeyed, the same counters, the same
    signed status frames byte for byte; no frame without the key's MAC is ever obeyed."""
    rng = np.random.default_rng(31)
    obeyed, refused = 0, 0
    for _ in range(60):
        data, signed = _signed_stream(rng, int(rng.integers(5, 60)))
        dc, dp = fw.CFrameDecoder(library, key=fw.TEST_KEY), FrameDecoder(statuses=False, key=fw.TEST_KEY)
        c, p = fw.FirmwareCore(library=library, key=fw.TEST_KEY), fw.FirmwareModel(key=fw.TEST_KEY)
        for chunk in _chunks(rng, data):
            assert dc.feed(chunk) == dp.feed(chunk)
            got_c, got_p = c.feed(chunk), p.feed(chunk)
            assert got_c == got_p and set(got_p) <= signed  # only frames with the key's MAC
            obeyed += len(got_p)
            dt = int(rng.integers(0, 400_000))
            assert c.tick_us(dt) == p.tick_us(dt)  # signed status (and limits) frames
            assert c.status() == p.status()
        for k in ("bytes_in", "frames", "crc_errors", "malformed", "invalid", "discarded_bytes", "bad_mac",
                  "missing_mac", "unkeyed_mac"):  # fmt: skip
            assert getattr(dc.stats, k) == getattr(dp.stats, k), k
        refused += p.status()["auth_failures"]
    assert obeyed > 200 and refused > 300  # measured: 388 obeyed, 536 refused for their MAC


# peak rate of eq. (9): gamma_A pi (zeta + 1) / T_p (power stroke), / zeta more in the recovery;
# against SERVO_RATE_MAX = 6.16 rad/s
BEATS = [(0, 1.0, False), (10, 1.0, False), (20, 1 / 3.5, False), (40, 1.0, False), (40, 2.0, True),
         (40, 3.5, True), (40, 1 / 3.5, True)]  # fmt: skip


@pytest.mark.parametrize(("amp_deg", "zeta", "rate_limited"), BEATS)
def test_servo_angles_follow_eq_9_over_whole_beats(library, robot, amp_deg, zeta, rate_limited):
    """20 ms ticks over 3 beats (a command every period, as the host sends them): while the rate
    limiter is not active the C servo angle is within 2e-3 rad of fishlab.fins.fin_angle; the
    C and Python cores agree throughout, and never move faster than SERVO_RATE_MAX."""
    c, p = fw.FirmwareCore(robot, library=library), fw.FirmwareModel(robot)
    a = math.radians(amp_deg)
    worst, limited, prev = 0.0, 0, None
    for k in range(150):
        if k % 50 == 0:
            cmd = Command(seq=k // 50, amp_right=a, amp_left=a / 2, zeta=zeta, epoch=99)
            frame = encode_command(cmd)
            assert len(c.feed(frame)) == len(p.feed(frame)) == 1
            beats = [FinBeat(robot.gamma0, x, robot.period, zeta) for x in (a, a / 2)]
            t0 = k * 0.02
        c.tick(0.02)
        p.tick(0.02)
        ang_c, ang_p = c.servo_angles(), p.servo_angles()
        assert np.allclose(ang_c, ang_p, atol=2e-5, rtol=0)
        if prev is not None:
            step = max(abs(x - y) for x, y in zip(ang_c, prev, strict=True))
            assert step <= fw.SERVO_RATE_MAX * 0.02 + 1e-6
        prev = ang_c
        st = c.status()
        if k >= 10 and any(st["rate_limited"]):  # after the first catch-up from neutral
            limited += 1
            continue
        if k >= 10:
            ref = [float(fin_angle((k + 1) * 0.02 - t0, beat)) for beat in beats]
            worst = max(worst, *(abs(x - y) for x, y in zip(ang_c, ref, strict=True)))
    assert (limited > 0) == rate_limited
    assert worst < 2e-3, worst


def test_watchdog_trips_at_exactly_1_5_s_in_both_cores(library):
    for core in (fw.FirmwareCore(library=library), fw.FirmwareModel()):
        assert len(core.feed(encode_command(Command(seq=1, amp_right=0.3, amp_left=0.3, epoch=4)))) == 1
        core.tick_us(1_499_999)
        assert core.status()["fin_state"] == "beating" and core.status()["watchdog"] == "armed"
        frame = core.tick_us(1)
        st = core.status()
        assert st["fin_state"] == "watchdog" and st["watchdog"] == "tripped" and st["watchdog_trips"] == 1
        core.tick(1.0)
        assert core.servo_angles() == pytest.approx((0.7854, 0.7854), abs=1e-6)
        assert FrameDecoder().feed_frames(frame) or frame == b""


# --- fault tests through FirmwareCore --------------------------------------------------------
def test_faults_through_the_c_core(library, robot):
    core = fw.FirmwareCore(robot, library=library)
    rng = np.random.default_rng(11)
    # garbage flood: nothing obeyed, the next valid frame is
    flood = rng.integers(0, 256, 200_000, dtype=np.uint8).tobytes()
    assert core.feed(flood) == []
    first = Command(seq=10, amp_right=0.3, amp_left=0.2, zeta=2.0, epoch=0xAAAA)
    assert core.feed(encode_command(first)) == [first.quantised()]
    # out-of-range values with a valid CRC: refused, counted, fins unchanged
    beyond = [Command(seq=11, amp_right=math.radians(45), epoch=0xAAAA),  # > amplitude_max
              Command(seq=12, zeta=4.0, epoch=0xAAAA), Command(seq=13, period=0.9, epoch=0xAAAA)]  # fmt: skip
    assert core.feed(b"".join(encode_command(c) for c in beyond)) == []
    assert core.status()["rejected"] == 3 and core.status()["fin_state"] == "beating"
    # replay after a stop: a late copy of a command sent before it is never obeyed
    stop = stop_command(14, 0xAAAA)
    assert core.feed(encode_command(stop)) == [stop]
    assert core.feed(encode_command(first)) == [] and core.status()["fin_state"] == "stopped"
    assert core.status()["stale"] == 1
    # host restart: a new epoch numbering from 0 is obeyed, nothing counted lost; the old
    # session's frames are then ignored
    lost = core.status()["lost"]
    again = Command(seq=0, amp_right=0.1, amp_left=0.1, zeta=1.0, epoch=0xBBBB)
    assert core.feed(encode_command(again)) == [again.quantised()]
    assert core.status()["lost"] == lost and core.status()["epoch"] == 0xBBBB
    assert core.feed(encode_command(Command(seq=15, amp_right=0.2, epoch=0xAAAA))) == []
    # silence: the watchdog
    core.tick(1.49)
    assert core.status()["fin_state"] == "beating"
    core.tick(0.01)
    assert core.status()["fin_state"] == "watchdog"


# --- through the emulator ----------------------------------------------------------------------
def _write(emu, data: bytes):
    fd = os.open(emu.port, os.O_WRONLY | os.O_NOCTTY)
    try:
        os.write(fd, data)
    finally:
        os.close(fd)


def _poll(emu, n_bytes, timeout=2.0):
    """Poll until ``n_bytes`` more bytes reached the firmware (pty delivery is asynchronous)."""
    import time

    got = []
    deadline = time.monotonic() + timeout
    start = emu.decoder.stats.bytes_in
    while time.monotonic() < deadline:
        got += emu.poll()
        if emu.decoder.stats.bytes_in - start >= n_bytes:
            break
        time.sleep(0.002)
    return got


def test_emulator_says_which_core_runs(library, monkeypatch):
    monkeypatch.setenv("FISHLAB_FIRMWARE_LIB", str(library))
    with RobotEmulator(clock=SimClock()) as emu:
        assert emu.core == "c" and "core='c'" in repr(emu) and isinstance(emu.firmware, fw.FirmwareCore)
    with RobotEmulator(clock=SimClock(), core="python") as emu:
        assert emu.core == "python" and "core='python'" in repr(emu)
    monkeypatch.setenv("FISHLAB_FIRMWARE_LIB", "/nonexistent/libfishcore.so")
    with RobotEmulator(clock=SimClock()) as emu:
        assert emu.core == "python"
    with pytest.raises(fw.FirmwareUnavailableError):
        RobotEmulator(clock=SimClock(), core="c")


@pytest.mark.parametrize("core", ["c", "python"])
def test_faults_through_the_emulator(library, monkeypatch, core):
    monkeypatch.setenv("FISHLAB_FIRMWARE_LIB", str(library))
    clock = SimClock()
    with RobotEmulator(clock=clock, core=core) as emu, RobotLink(emu.port, epoch=0x1234) as link:
        assert emu.core == core
        link.send_fins(0.3, 0.2, 2.0)
        assert len(_poll(emu, 23)) == 1
        # garbage flood then a command: still obeyed
        _write(emu, np.random.default_rng(1).integers(0, 256, 3000, dtype=np.uint8).tobytes())
        _poll(emu, 3000)
        sent = link.send_fins(0.25, 0.25, 1.5)
        assert [c.seq for c in _poll(emu, 23)] == [sent.seq]
        # stop, then a replay of the command sent before it: ignored, fins stay neutral
        link.stop()
        _poll(emu, 13)
        _write(emu, encode_command(sent))
        assert _poll(emu, 23) == [] and emu.servo_log[-1].reason == "stop"
        # out-of-range values with a valid CRC never reach the servos
        _write(emu, encode_command(Command(seq=50, amp_right=math.radians(42), epoch=0x1234)))
        assert _poll(emu, 23) == [] and emu.rejected == 1
        # host restart: new epoch, seq 0 (not 65535 - 50 lost frames). The old host is gone first
        # (one host per port: its link is closed, with its stop frame, before the new one opens)
        lost = emu.firmware.status()["lost"]
        link.close()
        _poll(emu, 13)
        with RobotLink(emu.port, epoch=0x5678) as second:
            cmd = second.send_fins(0.1, 0.1, 1.0)
            assert [c.epoch for c in _poll(emu, 23)] == [0x5678] and cmd.seq == 0
            assert emu.firmware.status()["lost"] == lost and emu.firmware.status()["sessions"] == 2
            # silence: neutral 1.5 s after the last command
            clock.advance(1.6)
            assert emu.fins.right.still and emu.servo_log[-1].reason == "watchdog"
            # status frames reached the host: epoch, last sequence number, fin state
            import time

            statuses = []
            for _ in range(100):
                statuses += second.poll_status()
                if statuses and statuses[-1].fin_state_name == "watchdog":
                    break
                time.sleep(0.005)
            assert statuses[-1].epoch == 0x5678 and statuses[-1].watchdog_name == "tripped"
            assert emu.status_frames_sent >= 2


# --- the live session's failsafe ---------------------------------------------------------------
def test_session_stops_when_the_robot_status_frames_stop(tmp_path):
    from fishlab.hardware.live import LiveConfig, Session
    from fishlab.sessionlog import read_status

    class MuteAfter:
        """The emulator's camera; from frame 90 (3 s) the robot's status frames are lost."""

        def __init__(self, emulator):
            self.emulator, self.k = emulator, 0
            self.base = emulator.camera
            self.calibration = self.base.calibration

        def read(self):
            if self.k == 90:
                self.emulator._transmit = lambda frame: None
            self.k += 1
            return self.base.read()

    session = Session("pid", log_root=tmp_path, camera=lambda emu: MuteAfter(emu))
    result = session.run(10.0)
    assert result.reason.startswith("robot silent")
    timeout = session.config.status_timeout
    assert 3.0 + timeout - 0.3 <= result.t[-1] <= 3.0 + timeout + 2 / 30
    assert session.emulator.servo_log[-1].reason == "stop"  # the stop frame was sent and obeyed
    status = read_status(result.log_dir)
    assert 8 <= len(status["t"]) <= 14 and np.all(status["t"] <= 3.0 + 1e-9)  # 4 Hz until muted
    assert np.all(status["fin_state"][status["t"] > 1.5] == 1)  # beating under the PID's commands
    assert len(result.statuses) == len(status["t"])
    path = tmp_path / "live.toml"
    text = Path(LiveConfig.default().source).read_text()
    for bad in ("0.1", "10.0"):
        path.write_text(text.replace("status_timeout = 1.0", f"status_timeout = {bad}"))
        with pytest.raises(ValueError, match="status_timeout"):
            LiveConfig.from_toml(path)


# --- setup.py without a compiler ---------------------------------------------------------------
def test_setup_py_without_a_c_compiler_prints_one_line_and_succeeds(tmp_path):
    root = FIRMWARE.parent
    shutil.copy(root / "setup.py", tmp_path / "setup.py")
    shutil.copytree(root / "firmware" / "core", tmp_path / "firmware" / "core")
    (tmp_path / "fishlab" / "hardware").mkdir(parents=True)
    env = {**os.environ, "CC": "/nonexistent/cc"}
    proc = subprocess.run([sys.executable, "setup.py", "-q", "build_ext", "--inplace"], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=300, check=False)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("fishlab:")]
    assert lines == ["fishlab: no C compiler found; the robot emulator will use the Python firmware model"]
    assert not list((tmp_path / "fishlab").rglob("*.so"))
