"""The robot emulator behind a pseudo-terminal: decoding, servo limits, watchdog, plant, camera."""

import math
import os
import time

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fishlab.hardware.emulator import WATCHDOG_TIMEOUT, RealClock, RobotEmulator, SimClock
from fishlab.hardware.link import (
    TYPE_COMMAND,
    VERSION,
    Command,
    LinkError,
    RobotLink,
    cobs_encode,
    crc16_ccitt_false,
)
from fishlab.hardware.vision import CameraCalibration, MarkerTracker
from fishlab.model import BeatPair, simulate_plant


def _poll_until(emu, count, timeout=2.0):
    """Poll (without advancing a SimClock) until ``count`` more frames were decoded (accepted,
    rejected by the robot or invalid); pty bytes reach the master side asynchronously."""

    def decoded():
        st = emu.decoder.stats  # a snapshot of the firmware core's counters
        return st.frames + st.invalid

    target = decoded() + count
    got = []
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        got += emu.poll()
        if decoded() >= target:
            break
        time.sleep(0.002)
    return got


@pytest.fixture
def sim():
    clock = SimClock()
    emu = RobotEmulator(clock=clock)
    link = RobotLink(emu.port)
    yield clock, emu, link
    link.close()
    emu.close()


def test_port_is_a_real_pseudo_terminal(sim):
    _, emu, _ = sim
    assert emu.port.startswith("/dev/") and os.path.exists(emu.port)
    assert emu.servo_log[-1].neutral and emu.servo_log[-1].reason == "start"


def test_watchdog_puts_fins_neutral_exactly_after_1_5_s_of_silence(sim):
    """Fault test (SimClock, deterministic): commands every 1 s keep the fins going; after the
    last one, the fins are neutral 1.5 s later (not before)."""
    clock, emu, link = sim
    for _ in range(3):
        link.send_fins(math.radians(30), math.radians(20), 2.0)
        assert len(_poll_until(emu, 1)) == 1
        clock.advance(0.5)
        assert not emu.fins.right.still
        clock.advance(0.5)
    last = emu.servo_log[-1]
    assert last.reason == "command" and last.t == pytest.approx(2.0)
    clock.advance(0.49)  # t = 3.49, 1.49 s after the last command
    assert not emu.fins.right.still
    clock.advance(0.02)
    assert emu.fins.right.still and emu.fins.left.still
    wd = emu.servo_log[-1]
    assert wd.reason == "watchdog" and wd.neutral
    assert wd.t - last.t == pytest.approx(WATCHDOG_TIMEOUT, abs=1e-12)


def test_watchdog_in_real_time_within_0_1_s():
    """Fault test (real time, ~1.6 s): the serving thread notices the silence on time."""
    with RobotEmulator(clock=RealClock()).start() as emu, RobotLink(emu.port) as link:
        link.send_fins(math.radians(25), math.radians(25), 3.0)
        deadline = time.monotonic() + 3.0
        while not (emu.servo_log[-1].reason == "watchdog") and time.monotonic() < deadline:
            time.sleep(0.01)
        cmd_event, wd = emu.servo_log[-2], emu.servo_log[-1]
        assert cmd_event.reason == "command" and wd.reason == "watchdog"
        assert abs(wd.noticed_at - cmd_event.noticed_at - WATCHDOG_TIMEOUT) <= 0.1
        assert emu.fins.right.still


def test_stop_command_is_immediate(sim):
    clock, emu, link = sim
    link.send_fins(0.5, 0.5, 3.0)
    _poll_until(emu, 1)
    clock.advance(0.3)
    link.stop()
    _poll_until(emu, 1)
    assert emu.servo_log[-1].reason == "stop" and emu.servo_log[-1].t == pytest.approx(0.3)
    assert emu.fins.right.still


def _raw(seq, counts, epoch=77):
    """A protocol-v2 command frame with any payload counts (a valid CRC)."""
    payload = b"".join(int(c).to_bytes(2, "big") for c in counts)
    raw = bytes((VERSION, TYPE_COMMAND)) + epoch.to_bytes(4, "big") + seq.to_bytes(2, "big") + payload
    return b"\x00" + cobs_encode(raw + crc16_ccitt_false(raw).to_bytes(2, "big")) + b"\x00"


def _servo_events_are_safe(emu):
    r = emu.robot
    for ev in emu.servo_log:
        for beat in (ev.pair.right, ev.pair.left):
            for v in (beat.gamma0, beat.gammaA, beat.zeta, beat.period):
                assert math.isfinite(v)
            r.check_beat(beat)  # raises if beyond the robot's limits


def test_robot_side_rejects_frames_beyond_its_servo_limits(sim):
    """A protocol-valid frame (good CRC) asking 45 deg > amplitude_max = 40 deg is dropped."""
    _, emu, _ = sim
    fd = os.open(emu.port, os.O_WRONLY | os.O_NOCTTY)
    try:
        os.write(fd, _raw(1, (7854, 1000, 20000, 7854, 1000)))  # 45 deg right
        os.write(fd, _raw(2, (5236, 5236, 40000, 7854, 1000)))  # zeta 4 > 3.5
        os.write(fd, _raw(3, (5236, 5236, 30000, 7854, 1000)))  # fine
        got = _poll_until(emu, 3)
    finally:
        os.close(fd)
    assert emu.rejected == 2 and [c.seq for c in got] == [3]
    _servo_events_are_safe(emu)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(counts=st.lists(st.tuples(*[st.integers(0, 0xFFFF)] * 5), min_size=1, max_size=6),
       garbage=st.binary(max_size=30))  # fmt: skip
def test_arbitrary_wire_values_never_reach_the_servos_out_of_range(counts, garbage):
    """Hypothesis: any payload values with a valid CRC, behind garbage; only commands within the
    robot's limits become servo events."""
    clock = SimClock()
    with RobotEmulator(clock=clock) as emu:
        stream = garbage + b"".join(_raw(k, c) for k, c in enumerate(counts))
        fd = os.open(emu.port, os.O_WRONLY | os.O_NOCTTY)
        try:
            os.write(fd, stream)
            _poll_until(emu, len(counts), timeout=1.0)
        finally:
            os.close(fd)
        _servo_events_are_safe(emu)
        assert len(emu.servo_log) - 1 + emu.rejected + emu.decoder.stats.invalid == len(counts)


@given(value=st.sampled_from([math.nan, math.inf, -math.inf, -0.1, 0.01, 4.0, 1e300]),
       field=st.sampled_from(["amp_right", "amp_left", "zeta"]))  # fmt: skip
@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
def test_host_side_never_sends_nan_inf_or_out_of_range(sim, value, field):
    _, emu, link = sim
    if field != "zeta" and 0 <= value <= 1:
        value = 0.8  # 46 deg > amplitude_max (0.01 and 4.0 are the bad zetas)
    args = {"amp_right": 0.2, "amp_left": 0.2, "zeta": 1.0, field: value}
    n_log = len(emu.servo_log)
    with pytest.raises(ValueError):
        link.send_fins(**args)
    time.sleep(0.005)
    assert emu.poll() == [] and len(emu.servo_log) == n_log


def test_port_closed_mid_stream_is_a_clean_link_error():
    """Fault test: the robot end disappears; the next send raises LinkError within 1 s and
    closing the link afterwards raises nothing."""
    emu = RobotEmulator(clock=RealClock()).start()
    link = RobotLink(emu.port)
    link.send_fins(0.3, 0.3, 2.0)
    emu.close()
    t0 = time.monotonic()
    with pytest.raises(LinkError, match="down"):
        for _ in range(3):
            link.send_fins(0.3, 0.3, 2.0)
    assert time.monotonic() - t0 < 1.0
    link.close()
    assert link.closed


def test_plant_matches_simulate_plant_beat_by_beat(sim, robot):
    clock, emu, link = sim
    x0 = emu.state()
    amps = [(30, 10), (20, 35), (0, 40)]
    for a_r, a_l in amps:
        link.send_fins(math.radians(a_r), math.radians(a_l), 2.5)
        _poll_until(emu, 1)
        clock.advance(1.0)
    got = emu.state()
    cmds = [ev for ev in emu.servo_log if ev.reason == "command"]
    beats = [BeatPair(ev.pair.right, ev.pair.left) for ev in cmds]
    ref = simulate_plant(robot, beats, x0).final
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-12)
    assert got[2] != 0.0  # the asymmetric beats turned it


def test_emulated_camera_shows_the_plant_pose(sim):
    clock, emu, link = sim
    link.send_fins(math.radians(35), math.radians(15), 3.0)
    _poll_until(emu, 1)
    clock.advance(0.7)
    tracker = MarkerTracker(CameraCalibration.default())
    pose = tracker.locate(emu.camera.read())
    true = emu.pose()
    assert pose is not None
    assert math.hypot(pose.x - true.x, pose.y - true.y) < 0.005
    assert abs(pose.psi - true.psi) < math.radians(2)


def test_bad_constructor_arguments():
    with pytest.raises(ValueError):
        RobotEmulator(clock=SimClock(), state0=[0, 0, math.nan, 0, 0, 0])
    with pytest.raises(ValueError):
        RobotEmulator(clock=SimClock(), watchdog_timeout=0)
    with pytest.raises(ValueError):
        RealClock(speed=0)
    with pytest.raises(ValueError):
        SimClock().advance(-1)
    c = Command(seq=0)
    assert c.amp_right == 0.0


def test_fishlab_emulate_prints_a_port_that_works():
    """``fishlab emulate`` (real time, ~3 s): the printed port accepts a RobotLink and the
    status lines count the frame received."""
    import subprocess
    import sys

    proc = subprocess.Popen(
        [sys.executable, "-m", "fishlab.cli", "emulate", "--duration", "2.5", "--status-every", "0.5"],
        stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        first = proc.stdout.readline()
        assert first.startswith("robot emulator on /dev/")
        port = first.split()[-1]
        with RobotLink(port) as link:
            link.send_fins(math.radians(30), math.radians(30), 3.0)
            out, _ = proc.communicate(timeout=120)  # generous: a cold numba cache compiles first
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0
    assert "frames 1" in out and "emulator closed" in out


def test_commands_exactly_at_the_limits_survive_the_wire_rounding(sim, robot):
    """zeta_min = 1/3.5 travels as 0.2857 (< zeta_min): the robot side accepts it as zeta_min."""
    clock, emu, link = sim
    cases = ((robot.amplitude_max, robot.zeta_min), (robot.amplitude_max, robot.zeta_max), (0.0, 1.0))
    for amp, zeta in cases:
        link.send_fins(amp, amp, zeta)
        assert len(_poll_until(emu, 1)) == 1
        ev = emu.servo_log[-1]
        assert ev.reason == "command" and ev.pair.right.zeta == zeta
        assert abs(ev.pair.left.gammaA - amp) <= 0.5e-4
        clock.advance(0.5)
    assert emu.rejected == 0
    _servo_events_are_safe(emu)
