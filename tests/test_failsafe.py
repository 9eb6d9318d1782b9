"""Fault injection: the live session fails safe (camera, signals, port, tracker, stalls, set-up).

Each test injects one fault into a session against the emulator, on the simulated clock where
it can (deterministic), or in a child process for signals, and checks that the fins are stopped,
the port and the emulator are closed and the reason is recorded.
"""

import math

import pytest

from fishlab.hardware import link as link_module
from fishlab.hardware.live import Session


def _session(tmp_path, **kwargs):
    kwargs.setdefault("log_root", tmp_path)
    return Session("pid", **kwargs)


def _open_links(port):
    return [ln for ln in list(link_module._OPEN_LINKS) if ln.url == port]


# --- 9. set-up is inside the clean-up ----------------------------------------------------------
class _BoomError(Exception):
    pass


@pytest.mark.parametrize("fault", ["camera factory", "view", "view interrupt", "log"])
def test_fault_during_set_up_still_stops_and_closes(tmp_path, monkeypatch, fault):
    """A failure or an interrupt while the session is being set up (after the emulator and the
    port are open) still sends the stop frame, closes port and emulator, and records why."""
    import fishlab.sessionlog as sessionlog

    def raiser(exc):
        def f(*args, **kwargs):
            raise exc

        return f

    kwargs = {}
    if fault == "camera factory":
        kwargs["camera"] = raiser(_BoomError("no camera"))
    elif fault == "view":
        kwargs["view"] = raiser(_BoomError("no display"))
    elif fault == "view interrupt":
        kwargs["view"] = raiser(KeyboardInterrupt())
    else:
        monkeypatch.setattr(sessionlog.SessionLog, "create", raiser(OSError(28, "No space left on device")))
    session = _session(tmp_path, **kwargs)
    if fault == "view interrupt":
        result = session.run(5.0)
        assert result.reason == "interrupted"
    else:
        with pytest.raises((_BoomError, OSError)):
            session.run(5.0)
        result = session.result
        assert result.reason.startswith("error: ") and result.reason != "running"
    emu = session.emulator
    assert emu is not None and "closed" in repr(emu)
    assert not _open_links(emu.port)
    assert emu.servo_log[-1].reason == "stop"  # the port was open: the robot received a stop frame
    assert result.cleanup_errors == []


# --- 1. a frozen camera is a lost camera -------------------------------------------------------
class FaultyCamera:
    """The emulator's camera, failing from frame ``start`` on: ``"frozen"`` returns a copy of
    the frame before, ``"same object"`` the very same array, ``"no frames"`` None, ``"blocked"``
    blocks in ``read()`` until released."""

    def __init__(self, emulator, start: int, kind: str):
        import threading

        self.emulator, self.base = emulator, emulator.camera
        self.calibration = self.base.calibration
        self.start, self.kind, self.frame, self.last = start, kind, 0, None
        self.release = threading.Event()

    def read(self):
        k, self.frame = self.frame, self.frame + 1
        if k < self.start:
            self.last = self.base.render(self.emulator.pose())
            return self.last
        if self.kind == "frozen":
            return self.last.copy()
        if self.kind == "same object":
            return self.last
        if self.kind == "no frames":
            return None
        self.release.wait(30.0)
        return None


def _inside(state, tank=(2.3, 1.2)):
    x, y = state[:, 0], state[:, 1]
    return bool(((x > 0) & (x < tank[0]) & (y > 0) & (y < tank[1])).all())


@pytest.mark.parametrize("kind", ["frozen", "same object", "no frames", "blocked"])
def test_frozen_or_silent_camera_is_a_lost_camera(tmp_path, kind):
    """The camera freezes (or stops giving frames, or blocks) 2 s in: fins to neutral 0.5 s
    later, no command after the freeze, the session stops 5 s later naming the camera fault,
    and the robot never leaves the tank."""
    cams = []

    def factory(emu):
        cams.append(FaultyCamera(emu, 60, kind))
        return cams[0]

    session = _session(tmp_path, camera=factory)
    try:
        result = session.run(20.0)
    finally:
        if cams:
            cams[0].release.set()
    t_freeze = 60 / 30
    assert result.reason in (f"markers lost ({_reason(kind)})", "leaving the tank")
    assert result.reason.startswith("markers lost")  # here: far from the walls
    assert result.t[-1] == pytest.approx(t_freeze + 5.0, abs=1.5 / 30)
    assert result.camera_faults[0][0] == pytest.approx(t_freeze) and result.camera_faults[0][2] == (
        "frozen" if kind == "same object" else kind
    )
    log = session.emulator.servo_log
    stops = [e for e in log if e.reason == "stop"]
    assert stops[0].t == pytest.approx(t_freeze + 0.5, abs=2 / 30)
    assert not [e for e in log if e.reason == "command" and e.t > t_freeze]
    assert _inside(result.arrays()["true_state"])
    assert log[-1].reason == "stop"


class StampedCamera:
    """Frames that differ (the synthetic camera's counter), but the source's own time stamp
    (``frame_time``) stops at ``start``: the source says it has nothing new."""

    def __init__(self, emulator, start: int):
        from fishlab.hardware.camera import SyntheticCamera

        self.emulator, self.start, self.frame = emulator, start, 0
        self.base = SyntheticCamera(pose_source=emulator.pose)
        self.calibration = self.base.calibration
        self.frame_time = None

    def read(self):
        k, self.frame = self.frame, self.frame + 1
        self.frame_time = min(k, self.start) / 30
        return self.base.read()


def test_camera_whose_time_stamp_stops_is_frozen(tmp_path):
    session = _session(tmp_path, camera=lambda emu: StampedCamera(emu, 60))
    result = session.run(10.0)
    assert result.reason == "markers lost (camera frozen)"
    assert result.camera_faults[0][0] == pytest.approx(61 / 30)


def _reason(kind):
    return {"frozen": "camera frozen", "same object": "camera frozen", "no frames": "no camera frames",
            "blocked": "camera read blocked"}[kind]  # fmt: skip


class FullThrust:
    """Both fins at full amplitude and zeta_max: straight ahead at the plant's top speed."""

    def reset(self):
        pass

    def step(self, t, state, reference):
        import math

        from fishlab.control import FinCommand

        return FinCommand(math.radians(40), math.radians(40), 3.5)


@pytest.mark.parametrize("freeze", [60, 900])  # 2 s in (X = 1.75 m), 30 s in (X = 2.08 m)
def test_frozen_camera_while_swimming_at_the_wall(tmp_path, freeze):
    """Full thrust towards the wall at X = 2.3 m when the camera freezes. Before: the estimate
    froze inside, the thrust went on, the session "completed" with the robot 0.96 m past the
    wall. Now: fins neutral 0.5 s later, the stale estimate's uncertainty in the tank check,
    and the robot stays inside."""
    session = Session(FullThrust(), initial_state=[1.7, 0.6, 0.0, 0.0, 0.0, 0.0], log_root=tmp_path,
                      camera=lambda emu: FaultyCamera(emu, freeze, "frozen"))  # fmt: skip
    result = session.run(120.0)
    assert result.reason in ("markers lost (camera frozen)", "leaving the tank")
    assert result.t[-1] <= freeze / 30 + 5.0 + 1e-9
    true = result.arrays()["true_state"]
    assert _inside(true) and true[:, 0].max() < 2.3 - 0.02


def test_stale_estimate_is_checked_with_its_uncertainty():
    """The tank check of a stale estimate uses the predicted position and a radius that grows
    with the staleness (max_speed while the fins may beat, one stopping distance after the stop
    frame, plus the prediction's own travel); a fresh estimate has none."""
    from fishlab.hardware.live import stopping_distance

    session = Session("pid")
    cfg, robot = session.config, session.robot
    assert session.uncertainty(0.02, 0.0) == 0.0
    r_beating = session.uncertainty(0.02, 0.4)
    assert r_beating == pytest.approx(cfg.max_speed * 0.4 + 0.02 * 0.4)
    r_stopped = session.uncertainty(0.02, 3.0, moving=0.5)
    coast = stopping_distance(cfg.max_speed, robot, cfg)
    assert r_stopped == pytest.approx(cfg.max_speed * 0.5 + coast + 0.06)
    state = [2.0, 0.6, 0.0, 0.02, 0.0, 0.0]  # 30 cm from the wall, 2 cm/s towards it
    assert not session.leaving_tank(state, (2.3, 1.2))
    assert not session.leaving_tank(state, (2.3, 1.2), staleness=0.5)
    assert session.leaving_tank(state, (2.3, 1.2), staleness=3.0, moving=0.5)


def test_max_speed_bounds_the_plant():
    """``max_speed`` (data/live.toml) bounds the plant's speed over full-amplitude beats (both
    fins or one, forward, neutral and backward zeta) from rest, peak 0.065 m/s."""
    import numpy as np

    from fishlab.hardware.live import LiveConfig
    from fishlab.model import BeatPair, simulate_plant
    from fishlab.params import RobotParams

    robot, vmax = RobotParams.paper(), LiveConfig.default().max_speed
    peak = 0.0
    for zeta in (robot.zeta_min, 1.0, robot.zeta_max):
        for left in (robot.amplitude_max, 0.0):
            pair = BeatPair(robot.beat(robot.amplitude_max, zeta), robot.beat(left, zeta))
            x = simulate_plant(robot, [pair] * 30, np.zeros(6)).x
            peak = max(peak, float(np.hypot(x[:, 3], x[:, 4]).max()))
    assert 0.05 < peak < vmax


# --- 2. SIGTERM and SIGHUP stop the fins as SIGINT does ----------------------------------------
class SignalCamera:
    """The emulator's camera; sends ``signum`` to this process at frame ``at``."""

    def __init__(self, emulator, at: int, signum: int, count: int = 1):
        self.emulator, self.base, self.calibration = emulator, emulator.camera, emulator.camera.calibration
        self.at, self.signum, self.count, self.frame = at, signum, count, 0

    def read(self):
        import os

        k, self.frame = self.frame, self.frame + 1
        if k == self.at:
            for _ in range(self.count):
                os.kill(os.getpid(), self.signum)
        return self.base.render(self.emulator.pose())


@pytest.mark.parametrize(("name", "count"), [("SIGTERM", 1), ("SIGHUP", 1), ("SIGTERM", 2)])
def test_sigterm_and_sighup_stop_the_fins_and_go_on_to_the_previous_handler(tmp_path, name, count):
    """On the simulated clock: the signal arrives 1.5 s in; the session ends at once with the stop
    frame, and only then does the handler installed before the session get the signal."""
    import signal

    signum = getattr(signal, name)
    seen = []

    def previous(sig, frame):
        seen.append((sig, session.emulator is not None and session.emulator.servo_log[-1].reason))

    old = signal.signal(signum, previous)
    try:
        session = _session(tmp_path, camera=lambda emu: SignalCamera(emu, 45, signum, count))
        result = session.run(10.0)
        assert signal.getsignal(signum) is previous  # restored
    finally:
        signal.signal(signum, old)
    assert result.reason == f"interrupted by {name}"
    assert result.t[-1] == pytest.approx(1.5, abs=1.5 / 30)
    assert session.emulator.servo_log[-1].reason == "stop"
    assert seen == [(signum, "stop")]  # delivered once, after the stop frame
    from fishlab.sessionlog import read_session

    assert read_session(result.log_dir)[0]["end"]["reason"] == f"interrupted by {name}"


_CHILD = """
import sys, time
from fishlab.hardware.camera import SyntheticCamera
from fishlab.hardware.live import Session
from fishlab.hardware.vision import Pose

port, root, mode = sys.argv[1:4]
camera = SyntheticCamera(pose_source=lambda: Pose(1.15, 0.6, 0.3))
session = Session("pid", port=port, camera=camera, log_root=root)
print("ready", flush=True)
if mode == "run":
    session.run(600.0)
else:
    session.start(600.0)
    while True:
        time.sleep(0.05)
"""


def _warm_session_kernels(root) -> None:
    """One short PID session on the built-in emulator (simulated clock): every kernel the child and
    the emulator use is compiled and cached before the timed part of a test."""
    from fishlab.hardware.camera import SyntheticCamera

    Session("pid", camera=SyntheticCamera(), log_root=root).run(2.0)


@pytest.mark.parametrize(("name", "mode"), [("SIGTERM", "run"), ("SIGHUP", "start")])
def test_signal_to_a_live_process_sends_the_stop_frame(tmp_path, name, mode):
    """A child process drives the robot (an emulator in this process, on a pseudo-terminal) and
    gets SIGTERM or SIGHUP: the robot receives a stop frame well before its 1.5 s watchdog, the
    process then ends by the signal (its default action), and the log is readable."""
    import signal
    import subprocess
    import sys
    import time

    from fishlab.hardware.emulator import RealClock, RobotEmulator
    from fishlab.sessionlog import read_session

    signum = getattr(signal, name)
    logs, err = tmp_path / "logs", tmp_path / "stderr.txt"
    # compile (and cache on disk) the numba kernels of the emulated robot and of a PID session in
    # this process first: on a fresh checkout the first use compiles them, and a child waiting for
    # frames while the real-clock emulator compiles its plant would meet its own failsafes instead
    _warm_session_kernels(tmp_path / "warm")
    with RobotEmulator(clock=RealClock()).start() as emu, err.open("w") as stderr:
        # the child starts with the signal's default action, as a process started from a shell
        # does; under nohup (this test run's own SIGHUP ignored) it would inherit the ignored
        # SIGHUP, which a session keeps ignored on purpose
        proc = subprocess.Popen([sys.executable, "-c", _CHILD, emu.port, str(logs), mode],
                                stdout=subprocess.DEVNULL, stderr=stderr,
                                preexec_fn=lambda: signal.signal(signum, signal.SIG_DFL))  # fmt: skip
        try:
            deadline = time.monotonic() + 60
            while not any(e.reason == "command" for e in emu.servo_log):
                assert proc.poll() is None, err.read_text()
                assert time.monotonic() < deadline, "no command from the child"
                time.sleep(0.05)
            time.sleep(0.3)
            t_signal = emu.clock.now()
            proc.send_signal(signum)
            proc.wait(timeout=60)  # a hang guard only: the stop frame's timing is asserted below
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        after = [e for e in emu.servo_log if e.noticed_at >= t_signal - 1e-3]
    assert proc.returncode == -signum, err.read_text()
    assert after and after[0].reason == "stop" and after[0].noticed_at - t_signal < 0.5
    (folder,) = list(logs.iterdir())
    header, data = read_session(folder)
    assert header["end"]["reason"] == f"interrupted by {name}"
    # the log holds the rows up to the signal: the command the robot obeyed, and frames after it
    # (how many frames a real-time loop reads in 0.3 s depends on the machine's load)
    from fishlab.sessionlog import FLAGS

    sent = (data["flags"] & FLAGS["new_command"]) > 0
    assert sent.any() and data["t"][-1] > data["t"][sent][0] and len(data["t"]) > 10


# --- 3. one host per robot port ----------------------------------------------------------------
def test_second_host_on_the_same_port_is_refused(tmp_path):
    """While one link holds the robot's port, a second link, a second session and another
    process are refused with an error naming the port; once it is closed the port is free."""
    import subprocess
    import sys

    from fishlab.hardware.camera import SyntheticCamera
    from fishlab.hardware.emulator import RobotEmulator, SimClock
    from fishlab.hardware.link import LinkError, RobotLink

    with RobotEmulator(clock=SimClock()) as emu:
        first = RobotLink(emu.port)
        with pytest.raises(LinkError, match=f"{emu.port}.*in use"):
            RobotLink(emu.port)
        session = Session("pid", port=emu.port, camera=SyntheticCamera(), log_root=tmp_path)
        with pytest.raises(LinkError, match=f"{emu.port}.*in use"):
            session.run(2.0)
        assert session.result.reason.startswith("link down") and not list(tmp_path.iterdir())
        code = "import sys; from fishlab.hardware.link import RobotLink; RobotLink(sys.argv[1])"
        other = subprocess.run([sys.executable, "-c", code, emu.port], capture_output=True, text=True,
                               timeout=60, check=False)  # fmt: skip
        assert other.returncode != 0 and "in use" in other.stderr and emu.port in other.stderr
        first.close()
        RobotLink(emu.port).close()  # free again


# --- 5. a stalled loop does not burst ----------------------------------------------------------
class StallCamera:
    """The emulator's camera; its read at frame ``at`` takes ``seconds`` of clock time (a stall)."""

    def __init__(self, emulator, at: int, seconds: float):
        self.emulator, self.base, self.calibration = emulator, emulator.camera, emulator.camera.calibration
        self.at, self.seconds, self.frame = at, seconds, 0

    def read(self):
        k, self.frame = self.frame, self.frame + 1
        if k == self.at:
            self.emulator.clock.advance(self.seconds)
        return self.base.render(self.emulator.pose())


@pytest.mark.parametrize(("stall", "commands", "skipped"), [
    (1.2, [1.0, 2.7, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0], []),         # step 2 late (at 2.7 s), none missed
    (2.0, [1.0, 3.5, 4.0, 5.0, 6.0, 7.0, 8.0], [(3.5, 1)]),      # step 2 missed, step 3 late
])  # fmt: skip
def test_a_stalled_loop_sends_the_late_step_and_skips_only_missed_ones(tmp_path, stall, commands, skipped):
    """Real-time pacing on a simulated clock; the loop stalls at t = 1.5 s. A step whose boundary
    passed during the stall is sent at the first frame after it (late); a step wholly missed (no
    frame before the next boundary) is skipped, not replayed; the frames resume at the frame rate
    (no burst)."""
    import numpy as np

    from fishlab.hardware.emulator import SimClock
    from fishlab.sessionlog import FLAGS, read_session

    session = _session(tmp_path, clock=SimClock(), realtime=True,
                       camera=lambda emu: StallCamera(emu, 45, stall))  # fmt: skip
    result = session.run(8.0)
    assert result.reason == "completed"
    _, log = read_session(result.log_dir)
    t, flags = log["t"], log["flags"]
    sent = t[(flags & FLAGS["new_command"]) > 0]
    np.testing.assert_allclose(sent, commands, atol=1e-6)
    assert [(pytest.approx(a, abs=1e-6), n) for a, n in skipped] == result.skipped_steps
    assert np.sum((flags & FLAGS["steps_skipped"]) > 0) == len(skipped)
    ((t_late, delay),) = result.late_steps
    assert t_late == pytest.approx(commands[1]) and delay == pytest.approx(commands[1] % 1.0)
    assert np.sum((flags & FLAGS["step_late"]) > 0) == 1
    # every command's latency (frame read to command written) and feedback are logged
    steps = (flags & FLAGS["new_command"]) > 0
    assert np.all(np.isfinite(log["latency"][steps])) and np.all(np.isnan(log["latency"][~steps]))
    assert np.all(np.isfinite(log["X_fb"][steps])) and len(result.step_latencies) == len(commands)
    after = t[t > 1.5 + stall - 0.1]
    assert np.diff(after).min() > 0.9 / 30  # no burst of frames


def test_a_loop_that_keeps_missing_steps_stops(tmp_path):
    """A 3 s stall at t = 1.5 s misses steps 2 and 3 in a row: the session stops, saying so
    (``[cadence] max_consecutive_missed = 2`` of data/live.toml), and sends the stop frame."""
    from fishlab.hardware.emulator import SimClock

    session = _session(tmp_path, clock=SimClock(), realtime=True,
                       camera=lambda emu: StallCamera(emu, 45, 3.0))  # fmt: skip
    result = session.run(8.0)
    assert result.reason.startswith("loop too slow: 2 consecutive control steps missed before t = 4.50 s")
    assert "[cadence]" in result.reason and result.skipped_steps == [(pytest.approx(4.5, abs=1e-6), 2)]
    assert session.emulator.servo_log[-1].neutral  # fins stopped


class SlowCamera:
    """The emulator's camera, each read taking ``seconds`` of clock time (a slow driver)."""

    def __init__(self, emulator, seconds: float):
        self.emulator, self.base, self.calibration = emulator, emulator.camera, emulator.camera.calibration
        self.seconds = seconds

    def read(self):
        self.emulator.clock.advance(self.seconds)
        return self.base.render(self.emulator.pose())


def test_a_loop_slower_than_the_camera_keeps_its_cadence(tmp_path):
    """45 ms camera reads at speed 1 (real-time pacing on a simulated clock, so the test does not
    depend on the machine's load): a command every t_s, each one at most one read late."""
    import numpy as np

    from fishlab.hardware.emulator import SimClock
    from fishlab.sessionlog import FLAGS, read_session

    session = _session(tmp_path, clock=SimClock(), realtime=True, camera=lambda emu: SlowCamera(emu, 0.045))
    result = session.run(6.0)
    assert result.reason == "completed" and result.skipped_steps == []
    _, log = read_session(result.log_dir)
    sent = log["t"][(log["flags"] & FLAGS["new_command"]) > 0]
    assert len(sent) == 5  # t = 1, ..., 5 s (none at 0: the observer's warm-up; the 6th after 6 s)
    np.testing.assert_allclose(np.floor(sent + 1e-9), [1, 2, 3, 4, 5])
    assert np.all(sent - np.floor(sent + 1e-9) <= 0.045 + 1e-6)
    # the robot obeyed: its watchdog never stopped the fins
    assert not any(e.reason == "watchdog" for e in session.emulator.servo_log)


# --- 4. the tracker never locks onto a decoy and never returns a clipped blob -------------------
def _fresh(cal, frame):
    from fishlab.hardware.vision import MarkerTracker

    return MarkerTracker(cal).locate(frame)


def _close(a, b, tol=1e-3):
    import math

    return (a is None and b is None) or (
        a is not None and b is not None and math.hypot(a.x - b.x, a.y - b.y) < tol
    )


def test_tracker_never_locks_onto_a_decoy():
    """A second red/blue pair (a decoy) comes into view, the robot's markers vanish for one
    frame, then both pairs are in view. Before: the tracker took the decoy and kept it. Now
    every frame gives what a fresh tracker gives: None while two pairs are in view, the robot
    once the decoy is gone."""
    import math

    from fishlab.hardware.camera import SyntheticCamera
    from fishlab.hardware.vision import CameraCalibration, MarkerTracker, Pose

    cal = CameraCalibration.default()
    cam = SyntheticCamera(cal, noise_std=4.0, jpeg_quality=85)
    decoy = Pose(1.55, 0.75, 2.0)
    tracker = MarkerTracker(cal)
    script = ["robot"] * 4 + ["both"] * 2 + ["decoy only"] + ["both"] * 4 + ["robot"] * 3
    for k, scene in enumerate(script):
        robot = Pose(1.0 + 0.002 * k, 0.5, 0.3)
        img = cam.render(robot, markers="none" if scene == "decoy only" else "both", effects=False)
        if scene != "robot":
            cam.draw_robot(img, decoy)
        frame = cam.apply_effects(img)
        q = tracker.locate(frame)
        assert _close(q, _fresh(cal, frame)), (k, scene, q)
        if scene == "both":
            assert q is None
        elif scene == "robot":
            assert q is not None and math.hypot(q.x - robot.x, q.y - robot.y) < 0.003
    assert tracker.stats.ambiguous == 6


def test_tracker_rejects_clipped_blobs_after_a_jump():
    """Jumps of 8-14 cm between tracked frames put a marker partly outside the window searched
    around the last pose. Before: the clipped blob's centroid gave a pose up to 5-8 mm off. Now
    blobs touching the window's edge are rejected and the pose is measured around the pair of
    the whole frame: as accurate as a fresh tracker's (noise-free frames: < 1 mm)."""
    import math

    import numpy as np

    from fishlab.hardware.camera import SyntheticCamera
    from fishlab.hardware.vision import CameraCalibration, MarkerTracker, Pose

    cal = CameraCalibration.default()
    cam = SyntheticCamera(cal)
    worst, clipped = 0.0, 0
    for ang in np.linspace(0, 2 * math.pi, 12, endpoint=False):
        for jump in (0.08, 0.11, 0.14):
            for psi in (0.0, math.pi / 2, 2.0):
                a = Pose(1.0, 0.6, psi)
                b = Pose(1.0 + jump * math.cos(ang), 0.6 + jump * math.sin(ang), psi)
                tracker = MarkerTracker(cal)
                assert tracker.locate(cam.render(a)) is not None
                q = tracker.locate(cam.render(b))
                assert q is not None
                worst = max(worst, math.hypot(q.x - b.x, q.y - b.y))
                clipped += tracker.stats.clipped
    assert clipped > 0  # the fault did occur
    assert worst < 0.001


# --- 7. config and API inputs always end in one clear error ------------------------------------
def _loaders():
    from fishlab.calibration import load_camera_file
    from fishlab.control.allocation import AllocationSettings
    from fishlab.control.backstepping import BacksteppingGains
    from fishlab.control.pid import PIDGains
    from fishlab.hardware.live import LiveConfig
    from fishlab.identification.identify import IdentificationDesign
    from fishlab.identification.observer import CameraModel, ObserverParams
    from fishlab.params import RobotParams
    from fishlab.settings import ExperimentConfig

    # name: (data file, loader, a safety-relevant key, an integer key or None)
    return {
        "robot": ("robot.toml", RobotParams.from_toml, "period", None),
        "experiment": ("experiment.toml", ExperimentConfig.from_toml, "control_period", "trials"),
        "observer": ("observer.toml", ObserverParams.default, "max_gap", None),
        "camera model": ("observer.toml", CameraModel.default, "frame_rate", None),
        "live": ("live.toml", LiveConfig.from_toml, "missing_stop", None),
        "camera": ("camera.toml", load_camera_file, "roi_margin", "width"),
        "allocation": ("allocation.toml", AllocationSettings.from_toml, "generations", "population_size"),
        "identification": ("identification.toml", IdentificationDesign.default, "bootstrap", "iterations"),
        "pid": ("pid.toml", PIDGains.from_toml, "kp", None),
        "backstepping": ("backstepping.toml", BacksteppingGains.from_toml, "K1", None),
    }


_FAULTS = ["implausible 1e308", "400-digit integer", "inf", "inf as integer", "nested arrays", "folder",
           "not UTF-8", "over 1 MiB", "not a table"]  # fmt: skip


@pytest.mark.parametrize("fault", _FAULTS)
@pytest.mark.parametrize("loader", list(_loaders()))
def test_every_loader_ends_in_one_parameter_error(tmp_path, loader, fault):
    """Each data file with each fault: one ParameterError naming the file (and the key and the
    bound where there is one); never OverflowError, RecursionError, IsADirectoryError or a bare
    UnicodeDecodeError, never an implausible value accepted."""
    import re

    from fishlab.params import ParameterError, data_path

    name, load, key, int_key = _loaders()[loader]
    text = data_path(name).read_text()
    path = tmp_path / name

    def setting(k, value):
        pattern = rf"^({re.escape(k)}\s*=\s*)[^#\n]+"
        assert re.search(pattern, text, flags=re.M), k
        return re.sub(pattern, lambda m: m.group(1) + value + " ", text, count=1, flags=re.M)

    words = [str(path)]
    if fault == "implausible 1e308":
        path.write_text(setting(key, "1e308"))
        words += [key, "must be"]
    elif fault == "400-digit integer":
        path.write_text(setting(key, "9" * 400))
        words += [key, "finite"]
    elif fault == "inf":
        path.write_text(setting(key, "inf"))
        words += [key, "finite"]
    elif fault == "inf as integer":
        path.write_text(setting(int_key or key, "inf"))
        words += [int_key or key, "finite"]
    elif fault == "nested arrays":
        path.write_text(setting(key, "[" * 3000 + "]" * 3000))
    elif fault == "folder":
        path.mkdir()
        words += ["folder"]
    elif fault == "not UTF-8":
        path.write_bytes(text.encode() + b"# caf\xe9\n")
        words += ["UTF-8"]
    elif fault == "over 1 MiB":
        path.write_text(text + ("#" * 99 + "\n") * 11000)
        words += ["MiB"]
    else:
        path.write_text(setting(key, "[1.0, 2.0]"))
        words += [key]
    with pytest.raises(ParameterError) as info:
        load(path)
    for word in words:
        assert word in str(info.value), (word, str(info.value))


@pytest.mark.parametrize(("name", "key", "value", "loader"), [
    ("robot.toml", "amplitude_max_deg", "inf", "robot"),
    ("identification.toml", "amplitude_max_deg", "inf", "identification"),
    ("identification.toml", "amplitude_max_deg", "400.0", "identification"),
    ("live.toml", "missing_stop", "1e308", "live"),
    ("live.toml", "missing_neutral", "1e-9", "live"),
    ("live.toml", "max_speed", "1e308", "live"),
    ("observer.toml", "frame_rate", "1e308", "camera model"),
    ("observer.toml", "frame_rate", "1e-300", "camera model"),
])  # fmt: skip
def test_values_that_would_disable_a_failsafe_are_refused(tmp_path, name, key, value, loader):
    """The values of the fault-injection review: refused, naming file, key and bound."""
    import re

    from fishlab.params import ParameterError, data_path

    load = _loaders()[loader][1]
    text = data_path(name).read_text()
    path = tmp_path / name
    path.write_text(re.sub(rf"^({key}\s*=\s*)[^#\n]+", rf"\g<1>{value} ", text, count=1, flags=re.M))
    with pytest.raises(ParameterError, match=rf"{re.escape(str(path))}.*{key} = .*must be") as info:
        load(path)
    assert re.search(r"must be (> |>= |a finite)", str(info.value))


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"log_root": "FILE"}, "is a file"),
    ({"log_root": "FILE/sub"}, "lies under the file"),
    ({"speed": 1e12}, "speed"),
    ({"speed": math.nan}, "speed"),
    ({"initial_state": [1.0, 0.5]}, "initial_state"),
    ({"initial_state": [1.0, 0.5, 0.0, math.inf, 0.0, 0.0]}, "initial_state"),
    ({"emulator_options": {"watchdog": 1.0}}, "emulator_options"),
    ({"camera": 42}, "camera"),
    ({"realtime": "yes"}, "realtime"),
])  # fmt: skip
def test_bad_session_arguments_raise_one_value_error(tmp_path, kwargs, match):
    """Bad Session(...) arguments: one ValueError naming the argument, before anything opens."""
    afile = tmp_path / "afile"
    afile.write_text("x")
    kwargs = {k: (str(v).replace("FILE", str(afile)) if k == "log_root" else v) for k, v in kwargs.items()}
    kwargs.setdefault("log_root", tmp_path / "logs")
    with pytest.raises(ValueError, match=match):
        Session("pid", **kwargs)


@pytest.mark.parametrize("duration", [math.inf, 1e12, math.nan, -1.0, 0.0, True, "10"])
def test_bad_duration_raises_one_value_error(tmp_path, duration):
    session = _session(tmp_path)
    for call in (session.run, session.start):
        with pytest.raises(ValueError, match="duration"):
            call(duration)
    assert session.emulator is None and session._thread is None  # nothing was started


# --- 8. a damaged session log loses only the damaged part --------------------------------------
def _small_log(folder, rows=4):
    from fishlab.sessionlog import SessionLog

    with SessionLog.create(folder, {"kind": "test"}) as log:
        for k in range(rows):
            log.append({"t": k / 30, "X_meas": 0.1 * k, "Y_meas": 0.2, "psi_meas": 0.0, "X_est": 0.3})
    return folder


def test_non_utf8_interrupted_last_line_loses_only_that_line(tmp_path):
    from fishlab.sessionlog import read_session

    folder = _small_log(tmp_path / "s")
    with (folder / "log.csv").open("ab") as fh:
        fh.write(b"0.2,\xff\xfe\x00garbage")  # a crash mid-write, bytes of a torn sector
    header, data = read_session(folder)
    assert len(data["t"]) == 4 and header["kind"] == "test"
    assert any("line 6" in w for w in header["read_warnings"])
    with (folder / "log.csv").open("ab") as fh:
        fh.write(b"\n")  # the same garbage as a complete last line
    header, data = read_session(folder)
    assert len(data["t"]) == 4 and header["read_warnings"]
    text = (folder / "log.csv").read_bytes().split(b"\n")
    text.insert(3, b"1.0,\xff,2")  # damage in the middle: strict raises, naming the line ...
    (folder / "log.csv").write_bytes(b"\n".join(text))
    with pytest.raises(ValueError, match="line 4"):
        read_session(folder)
    header, data = read_session(folder, strict=False)  # ... or it is skipped and reported
    assert len(data["t"]) == 4 and any("line 4" in w for w in header["read_warnings"])


def test_header_is_written_atomically_and_fsynced(tmp_path, monkeypatch):
    """header.json: temporary file, fsync, rename, fsync of the folder; a crash at the rename
    (of the rewrite with the end reason) leaves the previous header whole."""
    import os

    import fishlab.sessionlog as sessionlog
    from fishlab.sessionlog import SessionLog, read_session

    synced = []
    real_fsync = os.fsync
    monkeypatch.setattr(sessionlog.os, "fsync", lambda fd: (synced.append(os.readlink(f"/proc/self/fd/{fd}")),
                                                            real_fsync(fd)))  # fmt: skip
    log = SessionLog.create(tmp_path / "s", {"kind": "atomic"})
    assert synced[:2] == [str(tmp_path / "s" / ".header.json.tmp"), str(tmp_path / "s")]
    log.append({"t": 0.0})

    def crash(src, dst):
        raise OSError(5, "Input/output error")

    monkeypatch.setattr(sessionlog.os, "replace", crash)
    with pytest.raises(OSError):
        log.close(reason="completed")
    header, data = read_session(tmp_path / "s")
    assert header["kind"] == "atomic" and "end" not in header and len(data["t"]) == 1
    monkeypatch.undo()
    log2 = SessionLog.create(tmp_path / "t", {"kind": "atomic"})
    log2.close(reason="markers lost")
    assert read_session(tmp_path / "t")[0]["end"]["reason"] == "markers lost"


def test_duplicate_columns_are_refused_on_write_and_reported_on_read(tmp_path, monkeypatch):
    import fishlab.sessionlog as sessionlog
    from fishlab.sessionlog import SessionLog, read_session

    folder = _small_log(tmp_path / "s")
    lines = (folder / "log.csv").read_text().split("\n")
    lines[0] = lines[0].replace("X_est", "X_meas")  # two columns named X_meas
    (folder / "log.csv").write_text("\n".join(lines))
    header, data = read_session(folder)
    assert data["X_meas"][1] == pytest.approx(0.1) and data["X_meas.1"][1] == pytest.approx(0.3)
    assert any("X_meas" in w and "repeated" in w for w in header["read_warnings"])
    monkeypatch.setattr(sessionlog, "_NAMES", (*sessionlog._NAMES, "t"))
    with pytest.raises(ValueError, match="duplicate"):
        SessionLog.create(tmp_path / "dup", {})


@pytest.mark.parametrize("content", [b"[1, 2, 3]", b'"a string"', b"\xff\xfe{}", b"[" * 100000])
def test_header_that_is_not_an_object_gives_one_clear_error(tmp_path, content):
    """read_session raises one ValueError naming header.json; the identification CLI prints it
    on one line and exits 1 (it crashed with an AttributeError)."""
    from fishlab.identification.cli import main
    from fishlab.sessionlog import read_session

    folder = _small_log(tmp_path / "s")
    (folder / "header.json").write_bytes(content)
    with pytest.raises(ValueError, match=r"header\.json"):
        read_session(folder)
    assert main(["--session", str(folder), "--fast"]) == 1


def test_a_stall_at_the_end_is_not_a_completed_session(tmp_path):
    """A 3 s stall at t = 5.5 s of an 8 s session: the boundaries 6 and 7 s pass with no frame
    before the end, two missed steps in a row: the session says so instead of "completed"."""
    from fishlab.hardware.emulator import SimClock

    session = _session(tmp_path, clock=SimClock(), realtime=True,
                       camera=lambda emu: StallCamera(emu, 165, 3.0))  # fmt: skip
    result = session.run(8.0)
    assert result.reason.startswith("loop too slow: 2 consecutive control steps missed before the end")
    assert result.skipped_steps == [(8.0, 2)]
