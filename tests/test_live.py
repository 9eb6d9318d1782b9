"""Live session against the emulator: tracking loop, log, failsafes."""

import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from fishlab.control import FinCommand
from fishlab.hardware.live import LiveConfig, Session, stopping_distance
from fishlab.sessionlog import FLAGS, read_session


class HidingCamera:
    """The emulator's camera with both markers hidden on frames [start, start + count)."""

    def __init__(self, emulator, start: int, count: int, on_frame=None):
        self.base = emulator.camera
        self.calibration = self.base.calibration
        self.emulator = emulator
        self.start, self.count, self.frame = start, count, 0
        self.on_frame = on_frame

    def read(self):
        k, self.frame = self.frame, self.frame + 1
        if self.on_frame is not None:
            self.on_frame(k, self.emulator)
        hidden = self.start <= k < self.start + self.count
        return self.base.render(self.emulator.pose(), markers="none" if hidden else "both")


def _session(tmp_path, **kwargs):
    kwargs.setdefault("log_root", tmp_path)
    return Session("pid", **kwargs)


@pytest.fixture(scope="module")
def baseline(tmp_path_factory):
    session = _session(tmp_path_factory.mktemp("baseline"))
    return session, session.run(8.0)


def test_session_runs_logs_every_frame_and_stops_fins(baseline):
    session, result = baseline
    assert result.reason == "completed"
    n = len(result.t)
    assert n == 8 * 30 + 1
    header, data = read_session(result.log_dir)
    assert len(data["t"]) == n
    np.testing.assert_allclose(data["t"], result.t)
    assert header["mode"] == "emulator" and header["controller"] == "PID"
    assert not np.any(np.isnan(data["X_est"]))
    moving = ~np.isnan(data["beat_time"])  # NaN until the first command (fins still)
    assert moving.sum() > 0.8 * n and np.all(
        (data["beat_time"][moving] >= 0) & (data["beat_time"][moving] < 1)
    )
    # one command per t_s once the observer has warmed up (the first sample at t = 0 has none)
    assert np.sum((data["flags"] & FLAGS["new_command"]) > 0) == result.sent == 8
    # the last thing the robot did: a stop (sent when the session closed its link)
    assert session.emulator.servo_log[-1].reason == "stop"
    true = result.arrays()["true_state"]
    est = result.arrays()["estimate"]
    assert np.max(np.hypot(*(true[:, :2] - est[:, :2]).T)) < 0.01  # tracker + observer within 1 cm


@pytest.mark.parametrize(("count", "neutral", "reason"), [(10, 0, "completed"), (30, 1, "completed"),
                                                          (150, 1, "markers lost")])  # fmt: skip
def test_markers_removed(tmp_path, count, neutral, reason):
    start = 60  # 2 s in
    session = _session(tmp_path, camera=lambda emu: HidingCamera(emu, start, count))
    result = session.run(10.0)
    assert result.reason == reason
    assert len(result.neutral_events) == (neutral if reason == "completed" else 0)
    est = result.arrays()["estimate"]
    assert not np.any(np.isnan(est))
    stops = [e for e in session.emulator.servo_log if e.reason == "stop"]
    if count == 10:  # 0.33 s: the observer predicts through it, the fins keep going
        assert len(stops) == 1  # only the final one
    elif count == 30:  # 1 s: neutral after 0.5 s, then reacquired and the controller restarts
        (t_neutral, t_back) = result.neutral_events[0]
        assert t_neutral == pytest.approx(start / 30 + 0.5, abs=1.5 / 30)
        assert t_back == pytest.approx((start + count) / 30, abs=1.5 / 30)
        assert stops[0].t == pytest.approx(t_neutral, abs=2 / 30)
    else:  # 5 s: the session stops
        assert result.t[-1] == pytest.approx(start / 30 + 5.0, abs=2 / 30)


def test_port_closed_mid_session_stops_cleanly(tmp_path):
    def close_at(k, emulator):
        if k == 150:  # 5 s
            emulator.close()

    session = _session(tmp_path, camera=lambda emu: HidingCamera(emu, 10**9, 0, on_frame=close_at))
    result = session.run(20.0)
    assert result.reason.startswith("link down")
    assert 5.0 - 1.5 / 30 <= result.t[-1] <= 6.0 + 1e-9


def test_leaving_the_tank_stops(tmp_path):
    # heading for the wall at X = 2.3 m at 8 cm/s, 10 cm away
    session = _session(tmp_path, initial_state=[2.2, 0.6, 0.0, 0.08, 0.0, 0.0])
    result = session.run(10.0)
    assert result.reason == "leaving the tank"
    assert result.t[-1] < 1.0


def test_stopping_distance_grows_with_speed(robot):
    cfg = LiveConfig.default()
    assert stopping_distance(0.0, robot, cfg) == 0.0
    d1, d2 = stopping_distance(0.02, robot, cfg), stopping_distance(0.05, robot, cfg)
    assert 0 < d1 < d2 < 0.2


class BadController:
    """Asks for an amplitude far beyond the fins' range."""

    def __init__(self):
        self.solve_times = []

    def reset(self):
        pass

    def step(self, t, state, reference):
        return FinCommand(math.radians(80), 0.0, 2.0)


def test_out_of_range_command_never_reaches_the_servos(tmp_path):
    session = Session(BadController(), log_root=tmp_path)
    with pytest.raises(ValueError, match="amp_right"):
        session.run(5.0)
    assert session.result.reason.startswith("error")
    assert all(e.pair.right.gammaA <= session.robot.amplitude_max for e in session.emulator.servo_log)
    assert session.emulator.servo_log[-1].reason == "stop"


def test_bad_config_file_names_key(tmp_path):
    path = tmp_path / "live.toml"
    text = Path(LiveConfig.default().source).read_text()
    path.write_text(text.replace("missing_stop = 5.0", "missing_stop = 0.1"))
    with pytest.raises(ValueError, match="missing_stop"):
        LiveConfig.from_toml(path)


def test_sigkill_leaves_log_up_to_one_second_before(tmp_path):
    """A session killed with SIGKILL: its log holds every step completed up to 1 s before."""
    rng = np.random.default_rng(7)
    speed = 2.0
    for kill_after in rng.uniform(3.0, 6.0, 2):
        root = tmp_path / f"kill{kill_after:.2f}"
        proc = subprocess.Popen(
            [sys.executable, "-m", "fishlab.cli", "live", "--controller", "pid", "--duration", "600",
             "--speed", str(speed), "--log-root", str(root)],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        )  # fmt: skip
        time.sleep(kill_after)
        os.kill(proc.pid, signal.SIGKILL)
        killed_at = time.time()
        proc.wait()
        (folder,) = list(root.iterdir())
        header, data = read_session(folder)
        assert len(data["t"]) > 0
        # session time of the last logged row, as wall time
        last_wall = header["started_unix"] + data["t"][-1] / header["speed"]
        assert last_wall >= killed_at - 1.0 - 0.2  # 0.2 s: the time stamp is taken just after logging starts


def test_simulated_sessions_are_deterministic(tmp_path):
    runs = [Session("pid", log_root=tmp_path / str(k)).run(4.0) for k in range(2)]
    a, b = (r.arrays() for r in runs)
    a["commands"], b["commands"] = a["commands"][:, :3], b["commands"][:, :3]  # not the wall-clock solve time
    for key in a:
        np.testing.assert_array_equal(a[key], b[key])


def test_live_scores(baseline):
    from fishlab.hardware.live import live_scores

    _, result = baseline
    scores = live_scores(result)
    assert 0 <= scores["position_mean"] <= scores["position_max"] < 0.2
    assert 0 <= scores["heading_mean"] < 180


def test_the_frames_summary_says_when_frames_were_dropped():
    from fishlab.hardware.live import SessionResult

    full = SessionResult(t=[k / 30 for k in range(241)], sent=8)
    assert full.frames_summary(30.0) == "241 frames of 241 at 30 Hz over 8.0 s, 8 commands sent"
    late = SessionResult(t=[k * 8.0 / 64 for k in range(65)], sent=2, skipped_frames=170)
    text = late.frames_summary(30.0)
    assert text.startswith("65 frames of 241 at 30 Hz over 8.0 s (176 dropped: 170 skipped because the loop")
    assert SessionResult().frames_summary(30.0) == "no frames, 0 commands sent"
