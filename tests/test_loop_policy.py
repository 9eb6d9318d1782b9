"""The loop policy (fishlab.control.loop) and the one loop the simulation and the live session share.

The differential test at the end feeds the same camera frames to :func:`fishlab.experiment.run_trial`
(``measurement="frames"``) and to a live :class:`fishlab.hardware.live.Session` on the emulator's
simulated clock, and checks that the two runners give the controller the same feedback and send
the same commands.
"""

import math

import numpy as np
import pytest

from fishlab.control import Backstepping
from fishlab.control.loop import LoopPolicy
from fishlab.params import ParameterError, RobotParams
from fishlab.settings import LoopOptions

DEFAULT = LoopOptions.default()
INSTANT = DEFAULT.with_values(feedback="instantaneous")


def test_a_step_is_taken_at_the_first_frame_after_its_boundary():
    p = LoopPolicy(DEFAULT, control_period=1.0, beat_period=1.0, frame_rate=30.0)
    s0 = p.step_due(0.0)
    assert (s0.k, s0.boundary, s0.late, s0.skipped) == (0, 0.0, False, 0)
    assert p.step_due(0.5) is None and p.step_due(0.999) is None
    s1 = p.step_due(1.02)  # within a frame period: on time
    assert (s1.k, s1.late, s1.skipped) == (1, False, 0) and s1.delay == pytest.approx(0.02)
    s2 = p.step_due(2.5)  # half a period after its boundary: late, but taken
    assert (s2.k, s2.late, s2.skipped) == (2, True, 0)
    s5 = p.step_due(5.2)  # boundaries 3 and 4 passed with no frame: missed, not replayed
    assert (s5.k, s5.late, s5.skipped) == (5, True, 2)
    assert p.step_due(5.9) is None
    p.reset()
    assert p.step_due(0.0).k == 0


def test_the_policy_refuses_bad_timing():
    with pytest.raises(ParameterError, match="whole number of beat periods"):
        LoopPolicy(DEFAULT, control_period=1.5, beat_period=1.0)
    with pytest.raises(ValueError, match="frame_rate = 0"):
        LoopPolicy(DEFAULT, frame_rate=0)
    with pytest.raises(ValueError, match="LoopOptions"):
        LoopPolicy("default")


def _frames(policy, n=61, rate=30.0, valid_from=0):
    rng = np.random.default_rng(4)
    times = np.arange(n) / rate
    est = np.column_stack([1.0 + 0.01 * times, 0.5 + 0.002 * times, 0.2 + 0.05 * np.sin(2 * np.pi * times),
                           0.01 + 0.005 * rng.standard_normal(n), 0.001 * rng.standard_normal(n),
                           0.3 * np.cos(2 * np.pi * times)])  # fmt: skip
    policy.observe_many(times, est, np.arange(n) >= valid_from)
    return times, est


def test_feedback_views():
    inst = LoopPolicy(INSTANT)
    times, est = _frames(inst)
    t = times[-1]
    np.testing.assert_allclose(inst.feedback(t, 0.2), est[-1], rtol=1e-15)
    avg = LoopPolicy(DEFAULT)
    _frames(avg)
    x = avg.feedback(t, 0.2)
    window = (times > t - 1.0 + 1e-9) & (times <= t + 1e-9)
    assert window.sum() == 30
    mean = est[window].mean(axis=0)
    np.testing.assert_allclose(x[3:], mean[3:], rtol=1e-14)  # one whole beat: the wag averages out
    dt = t - times[window].mean()
    assert x[2] == pytest.approx(mean[2] + mean[5] * dt, abs=1e-14)
    psi = mean[2] + 0.5 * mean[5] * dt
    vX = math.cos(psi) * mean[3] - math.sin(psi) * mean[4]
    assert x[0] == pytest.approx(mean[0] + dt * vX, abs=1e-14)
    vel = LoopPolicy(DEFAULT.with_values(feedback="beat_average_velocity"))
    _frames(vel)
    xv = vel.feedback(t, 0.2)
    np.testing.assert_allclose(xv[:3], est[-1, :3], rtol=1e-15)
    np.testing.assert_allclose(xv[3:], mean[3:], rtol=1e-14)


def test_heading_on_the_branch_nearest_the_reference_and_readiness():
    p = LoopPolicy(INSTANT)
    assert not p.ready
    with pytest.raises(RuntimeError, match="no frame"):
        p.feedback(0.0, 0.0)
    p.observe(0.0, [1, 1, 0.1 + 4 * math.pi, 0, 0, 0], valid=False)
    assert not p.ready  # the observer's warm-up
    p.observe(1 / 30, [1, 1, 0.1 + 4 * math.pi, 0, 0, 0], valid=True)
    assert p.ready
    assert p.feedback(1 / 30, -5.0)[2] == pytest.approx(0.1 - 2 * math.pi)
    assert p.feedback(1 / 30, 3.0)[2] == pytest.approx(0.1)
    p.observe(2 / 30, None)  # no estimate: ignored
    p.forget()
    assert not p.ready


def test_effect_of_a_command():
    p = LoopPolicy(DEFAULT)
    e = p.effect(3.0)
    assert e.rule == "on_arrival" and e.arrival == pytest.approx(3.0 + DEFAULT.latency_s)
    q = LoopPolicy(DEFAULT.with_values(command_effect="next_beat"))
    assert q.effect(3.0).rule == "next_beat"


# --- the same frames through both runners --------------------------------------------------------
class Recorder:
    """A controller that records what it is given and what it returns (delegates to ``inner``)."""

    def __init__(self, inner):
        self.inner = inner
        self.seen = []

    def reset(self):
        self.inner.reset()
        self.seen = []

    def step(self, t, measured_state, reference):
        command = self.inner.step(t, measured_state, reference)
        self.seen.append((t, np.array(measured_state, float), command))
        return command


class Frames:
    """Frame ``i``: the robot rendered at a pose drifting along the reference with a wag, with the
    synthetic camera's noise seeded by ``i`` (the same image however often it is asked for)."""

    def __init__(self):
        from fishlab.hardware.camera import SyntheticCamera
        from fishlab.reference import paper_reference

        self.camera = SyntheticCamera(noise_std=3.0, blur_sigma=0.7)
        self.calibration = self.camera.calibration
        self.reference = paper_reference()

    def __call__(self, i, t=None, state=None):
        from fishlab.calibration import Pose

        t = i / 30.0
        X, Y, psi = self.reference.pose(0.8 * t)
        wag = 0.15 * math.sin(2 * math.pi * t)
        self.camera.rng = np.random.default_rng(1000 + i)
        self.camera.frames = i
        pose = Pose(float(X) + 0.02, float(Y) - 0.01, math.remainder(float(psi) + wag, 2 * math.pi))
        return self.camera.render(pose)


class ReplayCamera:
    """A live session's camera reading :class:`Frames` in order."""

    def __init__(self, frames):
        self.frames, self.calibration, self.i = frames, frames.calibration, 0

    def read(self):
        image = self.frames(self.i)
        self.i += 1
        return image


@pytest.mark.parametrize("controller", ["backstepping", "pid"])
def test_the_same_frames_give_the_same_commands_in_simulation_and_live(tmp_path, controller):
    from fishlab.control import PID
    from fishlab.experiment import run_trial
    from fishlab.hardware.live import Session
    from fishlab.scaling import controller_scaling

    robot = RobotParams.paper()

    def make():
        if controller == "pid":
            return Recorder(PID(robot, sample_time=1.0))
        return Recorder(Backstepping(robot, scaling=controller_scaling(), sample_time=1.0))

    duration = 12.0
    sim_ctrl, live_ctrl = make(), make()
    tr = run_trial(sim_ctrl, duration=duration, measurement="frames", frames=Frames(), seed=0)
    frames = Frames()
    session = Session(live_ctrl, camera=lambda emu: ReplayCamera(frames), log_root=tmp_path)
    result = session.run(duration)
    assert result.reason == "completed"
    assert session.loop == tr.info["loop"]  # the default loop, in both
    n = len(sim_ctrl.seen)
    assert n == 11 and len(live_ctrl.seen) == n + 1  # t = 1 ... 11 s (the live run also at 12 s)
    for (ts, xs, cs), (tl, xl, cl) in zip(sim_ctrl.seen, live_ctrl.seen, strict=False):
        assert ts == tl
        np.testing.assert_allclose(xl, xs, rtol=0, atol=1e-12)  # the same feedback
        np.testing.assert_allclose([cl.gamma_AR, cl.gamma_AL, cl.zeta], [cs.gamma_AR, cs.gamma_AL, cs.zeta],
                                   rtol=0, atol=1e-12)  # fmt: skip
    # the live session logged each step's latency and the feedback it gave the controller
    from fishlab.sessionlog import FLAGS, read_session

    header, log = read_session(result.log_dir)
    steps = (log["flags"] & FLAGS["new_command"]) > 0
    assert steps.sum() == n + 1 and np.all(log["latency"][steps] >= 0)
    np.testing.assert_allclose(log["X_fb"][steps][:n], [x[0] for _, x, _ in sim_ctrl.seen], rtol=1e-9)
    assert header["loop"]["feedback"] == "beat_average" and header["loop"]["command_effect"] == "on_arrival"
