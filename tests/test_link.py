"""The link frame (protocol v2, and the v1 decoder kept for captures), its stream decoder, status
frames and RobotLink over pyserial URLs."""

import math
import socket
import subprocess
import sys
import textwrap
import threading
import time
from itertools import combinations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fishlab.hardware.link import (
    COMMAND_FRAME_SIZE,
    MAX_ENCODED_STATUS,
    START,
    STATUS_FRAME_SIZE,
    STOP_FRAME_SIZE,
    TYPE_COMMAND,
    TYPE_STATUS,
    TYPE_STOP,
    VERSION,
    VERSION_1,
    Command,
    FrameDecoder,
    LinkError,
    RobotLink,
    Status,
    cobs_decode,
    cobs_encode,
    crc16_ccitt_false,
    encode_command,
    encode_command_v1,
    encode_status,
    stop_command,
)


def test_crc_is_ccitt_false_with_its_check_value():
    assert crc16_ccitt_false(b"123456789") == 0x29B1
    assert crc16_ccitt_false(b"") == 0xFFFF  # the initial value, no final xor


def test_frame_layout_matches_the_documented_table(robot):
    cmd = Command(seq=0x1234, amp_right=0.3, amp_left=0.2, zeta=2.5, bias=robot.gamma0, period=1.0,
                  epoch=0xA1B2C3D4)  # fmt: skip
    w = encode_command(cmd)
    assert len(w) == COMMAND_FRAME_SIZE == 23
    assert w[0] == 0 and w[-1] == 0 and 0 not in w[1:-1]  # delimiters; COBS removed every zero
    f = cobs_decode(w[1:-1])
    assert len(f) == 20
    assert f[0] == VERSION == 2 and f[1] == TYPE_COMMAND
    assert f[2:6] == b"\xa1\xb2\xc3\xd4"  # epoch
    assert f[6:8] == b"\x12\x34"
    assert int.from_bytes(f[8:10], "big") == 3000  # 0.3 rad in 1e-4 rad
    assert int.from_bytes(f[10:12], "big") == 2000
    assert int.from_bytes(f[12:14], "big") == 25000  # zeta in 1e-4
    assert int.from_bytes(f[14:16], "big") == round(robot.gamma0 / 1e-4)
    assert int.from_bytes(f[16:18], "big") == 1000  # period in ms
    assert int.from_bytes(f[18:20], "big") == crc16_ccitt_false(f[:18])
    s = encode_command(stop_command(7, epoch=1))
    assert len(s) == STOP_FRAME_SIZE == 13
    raw = cobs_decode(s[1:-1])
    assert raw[:8] == bytes((2, TYPE_STOP, 0, 0, 0, 1, 0, 7)) and len(raw) == 10
    # version 1, still decoded (old captures)
    v1 = encode_command_v1(cmd)
    assert len(v1) == 18 and v1[0] == START and v1[1] == 10 and v1[2] == VERSION_1
    assert FrameDecoder(version=1).feed(v1) == [Command(**{**cmd.quantised().__dict__, "epoch": 0})]


def test_cobs_edge_cases():
    nz = bytes(range(1, 256))
    cases = {b"": b"\x01", b"\x00": b"\x01\x01", b"\x00\x00": b"\x01\x01\x01",
             b"\x11\x22\x00\x33": b"\x03\x11\x22\x02\x33", nz[:254]: b"\xff" + nz[:254],
             nz[:255]: b"\xff" + nz[:254] + b"\x02\xff",
             nz[:254] + b"\x00": b"\xff" + nz[:254] + b"\x01\x01"}  # fmt: skip
    for raw, enc in cases.items():
        assert cobs_encode(raw) == enc and cobs_decode(enc) == raw
    rng = np.random.default_rng(5)
    for n in (1, 100, 253, 254, 255, 508, 1000):
        raw = rng.integers(0, 4, n, dtype=np.uint8).tobytes()  # many zero runs
        enc = cobs_encode(raw)
        assert 0 not in enc and cobs_decode(enc) == raw and len(enc) <= n + n // 254 + 1
    assert cobs_decode(b"\x05\x11\x22") is None and cobs_decode(b"\x03\x11\x00") is None


valid_commands = st.builds(
    Command,
    seq=st.integers(0, 0xFFFF),
    amp_right=st.floats(0.0, math.radians(40)),
    amp_left=st.floats(0.0, math.radians(40)),
    zeta=st.floats(1 / 3.5, 3.5),
    period=st.floats(0.5, 2.0),
)


@given(valid_commands, st.integers(0, 2**32 - 1))
def test_roundtrip_is_the_quantised_command(cmd, epoch):
    cmd = Command(**{**cmd.__dict__, "epoch": epoch})
    out = FrameDecoder().feed(encode_command(cmd))
    assert out == [cmd.quantised()]
    q = out[0]
    assert abs(q.amp_right - cmd.amp_right) <= 0.5e-4 + 1e-12
    assert abs(q.zeta - cmd.zeta) <= 0.5e-4 + 1e-12
    assert abs(q.period - cmd.period) <= 0.5e-3 + 1e-12
    assert encode_command(q) == encode_command(cmd)  # quantising twice changes nothing


bad_numbers = st.one_of(
    st.just(math.nan), st.just(math.inf), st.just(-math.inf), st.floats(-1e6, -1e-9), st.floats(1.6, 1e6)
)


@given(field=st.sampled_from(["amp_right", "amp_left", "zeta", "period"]), value=bad_numbers)
def test_non_finite_or_out_of_range_commands_are_refused(field, value):
    if field == "zeta" and 1.6 <= value <= 6.5:
        value = 7.0  # inside the protocol's zeta range; use a value outside it
    if field == "period" and 1.6 <= value <= 60:
        value = 61.0
    with pytest.raises(ValueError, match=field):
        Command(**{"seq": 0, "amp_right": 0.1, "amp_left": 0.1, "zeta": 1.0, field: value})


def test_encoder_revalidates_and_checks_robot_limits(robot):
    cmd = Command(seq=1, amp_right=0.2, amp_left=0.2, zeta=1.0)
    object.__setattr__(cmd, "amp_left", math.nan)  # bypass the constructor
    with pytest.raises(ValueError, match="amp_left"):
        encode_command(cmd)
    big = Command(seq=1, amp_right=math.radians(45), amp_left=0.1, zeta=1.0)  # protocol-valid
    encode_command(big)
    with pytest.raises(ValueError, match="amplitude_max"):
        encode_command(big, robot)
    with pytest.raises(ValueError, match="zeta"):
        encode_command(Command(seq=1, amp_right=0.1, amp_left=0.1, zeta=4.0), robot)
    with pytest.raises(ValueError, match="seq"):
        Command(seq=70000)
    with pytest.raises(ValueError, match="leaves"):
        Command(seq=0, amp_right=1.0, bias=0.5)
    with pytest.raises(TypeError):
        FrameDecoder().feed("not bytes")


def test_million_random_bytes_no_exception_no_false_accept():
    """Fault test: 10^6 uniform random bytes (about 3900 zero delimiters) in random chunks."""
    rng = np.random.default_rng(20261212)
    data = rng.integers(0, 256, 10**6, dtype=np.uint8).tobytes()
    cuts = np.sort(rng.integers(0, len(data), 20000))
    dec = FrameDecoder()
    accepted = []
    t0 = time.perf_counter()
    for a, b in zip(np.r_[0, cuts], np.r_[cuts, len(data)], strict=True):
        accepted += dec.feed(data[a:b])
    elapsed = time.perf_counter() - t0
    assert accepted == []
    assert dec.stats.bytes_in == 10**6 and dec.stats.frames == 0
    runs = [r for r in data.split(b"\x00")[:-1] if r]  # candidate frames between two zeros
    st_ = dec.stats
    assert st_.malformed + st_.crc_errors + st_.invalid == len(runs)
    tail = len(data.split(b"\x00")[-1])  # the incomplete last run (held, beyond 48 bytes dropped)
    assert st_.discarded_bytes == sum(map(len, runs)) + max(0, tail - MAX_ENCODED_STATUS)
    assert elapsed < 10.0  # measured ~0.05 s; benchmarks/link.py prints the throughput


def _flips(frame: bytes, bits) -> bytes:
    b = bytearray(frame)
    for k in bits:
        b[k // 8] ^= 1 << (k % 8)
    return bytes(b)


def _rewire(raw: bytes) -> bytes:
    return b"\x00" + cobs_encode(raw) + b"\x00"


_FOLLOW = encode_command(Command(seq=9, amp_right=0.2, amp_left=0.3, zeta=1.5, epoch=3))


@pytest.mark.parametrize("frame", [
    encode_command(Command(seq=513, amp_right=0.61, amp_left=0.05, zeta=3.3, epoch=0x00FF0001)),
    encode_command(stop_command(65535, epoch=0)),
], ids=["command", "stop"])  # fmt: skip
def test_every_raw_frame_with_one_to_three_flipped_bits_is_rejected(frame):
    """CRC-16/CCITT-FALSE has Hamming distance 4 at these lengths: flips of 1 to 3 bits of the
    raw frame (what COBS carries) are all rejected; exhaustive for 1 and 2 bits and (stop frame)
    3 bits, 30000 random 3-bit patterns of the command frame (seeded). A valid frame sent right
    after must still come through."""
    raw = cobs_decode(frame[1:-1])
    nbits = 8 * len(raw)
    expected = FrameDecoder().feed(_FOLLOW)
    patterns = [(k,) for k in range(nbits)] + list(combinations(range(nbits), 2))
    if nbits <= 80:
        patterns += list(combinations(range(nbits), 3))
    else:
        rng = np.random.default_rng(3)
        patterns += [tuple(rng.choice(nbits, 3, replace=False)) for _ in range(30000)]
    bad = 0
    for bits in patterns:
        out = FrameDecoder().feed(_rewire(_flips(raw, bits)) + _FOLLOW)
        bad += out != expected
    assert bad == 0, f"{bad} of {len(patterns)} corrupted frames accepted or the next frame lost"


@pytest.mark.parametrize("frame", [
    encode_command(Command(seq=513, amp_right=0.61, amp_left=0.05, zeta=3.3, epoch=0x00FF0001)),
    encode_command(stop_command(65535, epoch=0)),
], ids=["command", "stop"])  # fmt: skip
def test_flipped_bits_on_the_wire_never_cost_the_next_frame(frame):
    """Flips of the wire bytes (COBS code bytes and delimiters included). One flipped bit is
    always rejected (exhaustive). Two or three flipped bits that hit a COBS code byte move zero
    bytes inside the raw frame (many raw bits): the CRC then rejects all but about 2^-16 of them
    (counted, seeded patterns). In every case the next frame is decoded."""
    nbits = 8 * len(frame)
    expected = FrameDecoder().feed(_FOLLOW)
    for k in range(nbits):
        assert FrameDecoder().feed(_flips(frame, (k,)) + _FOLLOW) == expected, f"bit {k}"
    rng = np.random.default_rng(4)
    patterns = list(combinations(range(nbits), 2)) + [tuple(rng.choice(nbits, 3, replace=False))
                                                      for _ in range(30000)]  # fmt: skip
    chance = 0
    for bits in patterns:
        out = FrameDecoder().feed(_flips(frame, bits) + _FOLLOW)
        assert out[-1:] == expected, f"bits {bits}: the next frame was lost"
        chance += len(out) - 1
    assert chance <= 4 + 4 * len(patterns) / 65536, f"{chance} of {len(patterns)} accepted by chance"


def test_embedded_stop_frame_is_not_taken_for_a_frame():
    """A command whose payload holds a whole valid frame. Version 1 (no stuffing), fed one byte
    at a time, takes the embedded stop and loses the command; version 2 decodes the command."""
    # v1: seq low byte 0xA5 and the payload chosen so that bytes 5..12 are a valid v1 stop frame
    stop_seq = 0x0201
    stop = encode_command_v1(stop_command(stop_seq))
    assert stop[:4] == bytes((START, 0, VERSION_1, TYPE_STOP))
    payload = stop[1:] + b"\x00\x00\x00"  # after the start byte (the command's seq low byte)
    counts = [int.from_bytes(payload[k : k + 2], "big") for k in range(0, 10, 2)]
    body = bytes((10, VERSION_1, TYPE_COMMAND, 0x12, START))
    body += b"".join(c.to_bytes(2, "big") for c in counts)
    v1_command = bytes((START,)) + body + crc16_ccitt_false(body).to_bytes(2, "big")
    dec1 = FrameDecoder(version=1)
    out1 = [c for b in v1_command for c in dec1.feed(bytes((b,)))]
    assert [c.stop for c in out1] == [True]  # the version-1 failure
    # v2: the command's raw payload is the raw stop frame of its own epoch, byte for byte
    epoch = 0x0F0F0F0F
    stop_raw = cobs_decode(encode_command(stop_command(7854, epoch))[1:-1])
    counts = [int.from_bytes(stop_raw[k : k + 2], "big") for k in range(0, 10, 2)]
    raw = bytes((VERSION, TYPE_COMMAND)) + epoch.to_bytes(4, "big") + (11).to_bytes(2, "big")
    raw += b"".join(c.to_bytes(2, "big") for c in counts)
    wire = _rewire(raw + crc16_ccitt_false(raw).to_bytes(2, "big"))
    dec2 = FrameDecoder()
    out2 = [c for b in wire for c in dec2.feed(bytes((b,)))]
    assert dec2.stats.frames + dec2.stats.invalid == 1  # one frame, whatever its values
    assert all(not c.stop for c in out2)


def test_lost_final_crc_byte_costs_only_its_frame():
    """The frame that lost its last CRC byte is dropped at its delimiter and the next frame is
    decoded, also when the trailing delimiter is lost as well, in any chunking."""
    a = Command(seq=1, amp_right=0.3, amp_left=0.1, zeta=2.0, epoch=5)
    b = Command(seq=2, amp_right=0.1, amp_left=0.3, zeta=0.5, epoch=5)
    wa, wb = encode_command(a), encode_command(b)
    raw = cobs_decode(wa[1:-1])
    no_crc_byte = _rewire(raw[:-1])
    cases = [(no_crc_byte + wb, [b]), (wa[:-2] + b"\x00" + wb, [b]), (wa[:-2] + wb, [b]),
             (wa[:-1] + wb, [a, b])]  # only the trailing delimiter lost: b's leading one ends a
    for stream, expected in cases:
        for chunk in (len(stream), 1):
            dec = FrameDecoder()
            out = [c for k in range(0, len(stream), chunk) for c in dec.feed(stream[k : k + chunk])]
            assert out == [c.quantised() for c in expected], stream.hex()


def test_status_frames_roundtrip_and_are_kept_apart_from_commands():
    status = Status(epoch=0xDEADBEEF, seq=17, last_seq=4242, fin_state=1, watchdog=1, flags=3,
                    watchdog_left=1.499, supply_voltage=None, uptime=123.456, accepted=4243, bad_frames=3,
                    rejected=1, stale=2, lost=5)  # fmt: skip
    w = encode_status(status)
    assert len(w) == STATUS_FRAME_SIZE == 42 and cobs_decode(w[1:-1])[1] == TYPE_STATUS
    assert cobs_decode(w[1:-1])[8 + 7 : 8 + 9] == b"\xff\xff"  # supply absent
    cmd = Command(seq=1, amp_right=0.1, amp_left=0.1, epoch=9)
    dec = FrameDecoder()
    assert dec.feed(w + encode_command(cmd) + w) == [cmd.quantised()]
    assert dec.take_statuses() == [status, status] and dec.take_statuses() == []
    assert dec.last_status == status and status.fin_state_name == "beating" and status.session
    assert dec.feed_frames(w) == [status]
    robot_side = FrameDecoder(statuses=False)  # the robot takes no status frames
    assert robot_side.feed(w) == [] and robot_side.stats.malformed == 1
    with_supply = Status(**{**status.__dict__, "supply_voltage": 7.4})
    assert FrameDecoder().feed_frames(encode_status(with_supply)) == [with_supply]


def test_a_new_epoch_is_a_new_session_not_lost_frames():
    dec = FrameDecoder()
    first = [encode_command(Command(seq=s, amp_right=0.1, epoch=1)) for s in (65530, 65531)]
    restart = [encode_command(Command(seq=s, amp_right=0.1, epoch=2)) for s in (0, 1)]
    assert len(dec.feed(b"".join(first + restart))) == 4
    assert dec.stats.lost == 0 and dec.stats.out_of_order == 0 and dec.stats.sessions == 2


garbage = st.lists(
    st.one_of(
        st.binary(max_size=40),
        st.just(bytes([START])),
        st.just(bytes([0, 3, VERSION, TYPE_COMMAND])),  # plausible header, no frame
        st.builds(lambda c, n: encode_command(c)[:n], valid_commands, st.integers(1, 21)),  # truncated
    ),
    max_size=4,
).map(b"".join)


@settings(max_examples=150, deadline=None)
@given(
    cmds=st.lists(st.one_of(valid_commands, st.builds(stop_command, st.integers(0, 0xFFFF))), min_size=1,
                  max_size=12),
    gaps=st.lists(garbage, min_size=13, max_size=13),
    seed=st.integers(0, 2**32 - 1),
)  # fmt: skip
def test_all_frames_recovered_between_garbage_with_random_chunking(cmds, gaps, seed):
    stream = b"".join(gaps[k] + encode_command(c) for k, c in enumerate(cmds)) + gaps[-1]
    rng = np.random.default_rng(seed)
    cuts = np.sort(rng.integers(0, len(stream) + 1, rng.integers(0, 30)))
    dec = FrameDecoder()
    out = []
    for a, b in zip(np.r_[0, cuts], np.r_[cuts, len(stream)], strict=True):
        out += dec.feed(stream[a:b])
    assert out == [c.quantised() for c in cmds]


def test_counts_crc_errors_lost_and_duplicate_sequence_numbers():
    dec = FrameDecoder()
    frames = [encode_command(Command(seq=s, amp_right=0.1, amp_left=0.1, zeta=1.0))
              for s in (65533, 65534, 65535, 0, 3, 3, 4)]  # fmt: skip
    corrupt = bytearray(frames[1])
    corrupt[8] ^= 0x40
    out = dec.feed(frames[0] + bytes(corrupt) + b"".join(frames[2:]))
    assert [c.seq for c in out] == [65533, 65535, 0, 3, 3, 4]
    assert dec.crc_errors == 1
    assert dec.lost == 1 + 2  # 65534 (corrupted) and 1, 2; the wrap 65535 -> 0 loses nothing
    assert dec.stats.duplicates == 1


def _raw_frame(mtype, seq, payload: bytes, version=VERSION) -> bytes:
    raw = bytes((version, mtype)) + (1).to_bytes(4, "big") + seq.to_bytes(2, "big") + payload
    return _rewire(raw + crc16_ccitt_false(raw).to_bytes(2, "big"))


def test_valid_crc_but_out_of_range_values_are_dropped_and_counted():
    zero_zeta = b"".join(v.to_bytes(2, "big") for v in (1000, 1000, 0, 7854, 1000))
    huge_amp = b"".join(v.to_bytes(2, "big") for v in (30000, 1000, 10000, 7854, 1000))
    dec = FrameDecoder()
    assert dec.feed(_raw_frame(TYPE_COMMAND, 1, zero_zeta) + _raw_frame(TYPE_COMMAND, 2, huge_amp)) == []
    assert dec.stats.invalid == 2
    # wrong version, unknown type, wrong length are malformed even with a valid CRC
    bad = _raw_frame(TYPE_STOP, 3, b"", version=1) + _raw_frame(0x7F, 4, b"")
    bad += _raw_frame(TYPE_STOP, 5, b"\x01")
    assert dec.feed(bad) == []
    assert dec.stats.malformed == 3


def test_robot_link_over_loop_url_reads_back_what_it_sends():
    with RobotLink("loop://") as link:
        sent = link.send_fins(math.radians(30), math.radians(10), 2.0)
        assert sent.seq == 0 and link.read() == [sent.quantised()]
        with pytest.raises(ValueError):
            link.send_fins(math.nan, 0.1, 1.0)
        with pytest.raises(ValueError):
            link.send_fins(math.radians(41), 0.1, 1.0)  # beyond amplitude_max of data/robot.toml
        assert link.read() == []  # nothing was written
        stop = link.stop()
        assert link.read() == [stop.quantised()] and stop.stop
    assert link.closed
    with pytest.raises(LinkError, match="closed"):
        link.send(Command(seq=0))
    link.close()  # idempotent


def _tcp_collector():
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(1)
    received = bytearray()

    def serve():
        conn, _ = srv.accept()
        with conn:
            while chunk := conn.recv(4096):
                received.extend(chunk)
        srv.close()

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    return srv.getsockname()[1], received, thread


def test_socket_url_and_stop_sent_when_a_with_block_raises():
    port, received, thread = _tcp_collector()
    with pytest.raises(KeyboardInterrupt), RobotLink(f"socket://127.0.0.1:{port}") as link:
        link.send_fins(0.3, 0.3, 3.0)
        raise KeyboardInterrupt
    thread.join(timeout=5)
    out = FrameDecoder().feed(bytes(received))
    assert [c.stop for c in out] == [False, True] and [c.seq for c in out] == [0, 1]


def test_stop_sent_at_interpreter_exit_without_close():
    port, received, thread = _tcp_collector()
    code = textwrap.dedent(f"""
        from fishlab.hardware.link import RobotLink
        link = RobotLink("socket://127.0.0.1:{port}")
        link.send_fins(0.3, 0.3, 3.0)
        # no close(): the atexit hook must send the stop command
    """)
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60)
    thread.join(timeout=5)
    out = FrameDecoder().feed(bytes(received))
    assert [c.stop for c in out] == [False, True]


def test_unreachable_port_is_a_clear_link_error():
    with pytest.raises(LinkError, match="cannot open"):
        RobotLink("/dev/does-not-exist-fishlab")
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    free = srv.getsockname()[1]
    srv.close()
    with pytest.raises(LinkError, match="cannot open"):
        RobotLink(f"socket://127.0.0.1:{free}")


def test_robot_side_accepts_only_the_wire_rounding_beyond_a_limit(robot):
    from fishlab.hardware.link import RobotLimits, accept_on_robot

    # what arrives for a host command exactly at the limits: amplitude_max 0.6981317 travels as
    # 0.6981 and zeta_min 1/3.5 as 0.2857 (below zeta_min): obeyed, zeta set to zeta_min
    near = Command(seq=0, amp_right=robot.amplitude_max, amp_left=0.1, zeta=robot.zeta_min).quantised()
    assert near.zeta < robot.zeta_min
    got = accept_on_robot(near, robot)
    assert got.amp_right == near.amp_right and got.zeta == robot.zeta_min and got.amp_left == 0.1
    lim = RobotLimits.from_robot(robot)
    got = (lim.amp_max, lim.zeta_min, lim.zeta_max, lim.bias_min, lim.period_min)
    assert got == (6981, 2857, 35000, 7854, 1000)
    far_out = (Command(seq=0, amp_right=0.6982), Command(seq=0, zeta=robot.zeta_max + 1e-4),
               Command(seq=0, zeta=0.2856), Command(seq=0, period=1.001),
               Command(seq=0, bias=0.7853))  # fmt: skip
    for far in far_out:
        assert lim.refusal(far) is not None
        with pytest.raises(ValueError, match="refuses"):
            accept_on_robot(far, robot)
    edge = Command(seq=0, amp_right=math.pi / 2, bias=math.pi / 2)  # 15708e-4 > pi/2 on the wire
    with pytest.raises(ValueError, match="rounded"):
        encode_command(edge)


def test_robot_link_draws_an_epoch_per_session_and_reads_status_frames():
    with RobotLink("loop://") as a, RobotLink("loop://") as b:
        assert a.epoch != b.epoch and 0 < a.epoch < 2**32
        sent = a.send_fins(0.2, 0.2, 1.0)
        assert sent.epoch == a.epoch and a.read() == [sent.quantised()]
        assert a.last_status is None
        status = Status(epoch=a.epoch, seq=0, last_seq=0, fin_state=1, watchdog=1, flags=1, watchdog_left=1.5,
                        supply_voltage=None, uptime=0.25, accepted=1, bad_frames=0, rejected=0, stale=0,
                        lost=0)  # fmt: skip
        a._port.write(encode_status(status))  # loop://: what is written is read back
        assert a.poll_status() == [status] and a.last_status == status and a.poll_status() == []
    with RobotLink("loop://", epoch=12345) as c:
        assert c.stop().epoch == 12345
    with pytest.raises(ValueError, match="epoch"):
        RobotLink("loop://", epoch=-1)


def test_the_authenticated_decoder_accepts_nothing_without_the_key():
    """10^6 random bytes, and 20000 forged frames (a random MAC under a valid CRC: a transmitter
    without the key) between valid signed ones: only the signed frames come out."""
    from fishlab.hardware.link import MAC_LEN

    key = bytes(range(32))
    rng = np.random.default_rng(20261213)
    dec = FrameDecoder(key=key)
    assert dec.feed(rng.integers(0, 256, 10**6, dtype=np.uint8).tobytes()) == [] and dec.stats.frames == 0
    sent, parts = [], []
    for k in range(20000):
        cmd = Command(seq=k % 65536, amp_right=0.3, amp_left=float(rng.uniform(0, 0.6)), zeta=2.0, epoch=77)
        raw = cobs_decode(encode_command(cmd, key=key)[1:-1])
        forged = raw[: -2 - MAC_LEN] + rng.bytes(MAC_LEN)
        parts.append(_rewire(forged + crc16_ccitt_false(forged).to_bytes(2, "big")))
        if k % 4 == 0:
            parts.append(encode_command(cmd, key=key))
            sent.append(cmd.quantised())
    dec = FrameDecoder(key=key)
    assert dec.feed(b"".join(parts)) == sent
    assert dec.stats.bad_mac == 20000 and dec.stats.frames == len(sent)
