"""Closed-loop simulator: timing, measurement chain, metrics, experiments (with test controllers)."""

import math

import numpy as np
import pytest

from fishlab.control.common import FinCommand
from fishlab.experiment.simulation import Experiment, compare, initial_state_near, run_trial
from fishlab.metrics import (
    EXTRA_METRIC_KEYS,
    METRIC_KEYS,
    control_effort,
    error_score,
    orientation_error,
    position_error,
    steady_state_mean,
)
from fishlab.model import BeatPair, simulate_plant
from fishlab.params import FinBeat
from fishlab.reference import circle_reference, paper_reference
from fishlab.settings import LoopOptions, experiment_config

EARLIER = LoopOptions.paper_literal()


class Const:
    """Always the same fin command."""

    def __init__(self, aR=None, aL=None, zeta=3.5):
        a20 = math.radians(20)
        self.command = FinCommand(a20 if aR is None else aR, a20 if aL is None else aL, zeta)

    def reset(self):
        pass

    def step(self, t, measured_state, reference):
        return self.command


class Counter:
    """Command k has amplitudes (k mod 4) * 5 deg, so beats can be matched to steps."""

    def reset(self):
        self.k = 0

    def step(self, t, measured_state, reference):
        a = math.radians(5.0 * (self.k % 4))
        self.k += 1
        return FinCommand(a, 0.5 * a, 2.0)


class Spy:
    """Records what the controller is given; fins still."""

    def reset(self):
        self.seen = []

    def step(self, t, measured_state, reference):
        self.seen.append((t, np.array(measured_state, dtype=float), reference))
        return FinCommand.neutral()


X0 = np.array([1.0, 0.6, 0.3, 0.0, 0.0, 0.0])


# --- metrics -----------------------------------------------------------------------------------
def test_metric_functions():
    assert position_error([[3.0, 4.0]], [[0.0, 0.0]]).tolist() == [5.0]
    wrapped = orientation_error([math.pi - 0.1, 0.2], [-math.pi + 0.1, 4 * math.pi])
    np.testing.assert_allclose(wrapped, [0.2, 0.2])
    mean, std = error_score(np.array([1.0, 3.0]))
    assert (mean, std) == (2.0, 1.0)
    # two beats of 1 s, the second cut at t_end = 1.5 s
    assert control_effort([0.0, 1.0], 1.0, [0.1, 0.2], [0.3, 0.0], t_end=1.5) == pytest.approx(0.4 + 0.1)
    assert control_effort([0.0], 1.0, [0.5], [0.5], t_end=2.0, t_start=0.5) == pytest.approx(0.5)
    t = np.arange(11.0)
    assert steady_state_mean(t, t, window=2.0) == pytest.approx(9.0)
    with pytest.raises(ValueError):
        position_error([[0.0, np.nan]], [[0.0, 0.0]])
    with pytest.raises(ValueError):
        control_effort([0.0], 1.0, [-0.1], [0.0], t_end=1.0)
    with pytest.raises(ValueError):
        error_score([])


# --- timing and plant ----------------------------------------------------------------------------
def test_commands_take_effect_at_the_next_beat():
    # the earlier loop: mid-beat samples, 0.35 s latency
    tr = run_trial(Counter(), duration=6.0, initial_state=X0, measurement="exact", loop=EARLIER)
    assert tr.control_t.tolist() == [0.0, 1.0, 2.0, 3.0, 4.0, 5.0]
    # fins still until the first beat start (half a beat), then command k runs from t_k + 0.5 s
    assert tr.beat_start[0] == 0.0 and tr.beat_period[0] == 0.5 == tr.info["beat_phase"]
    assert tr.beat_commands[0, :2].tolist() == [0.0, 0.0]
    for j in range(1, len(tr.beat_start)):
        k = j - 1
        delay = tr.beat_start[j] - tr.control_t[k]
        assert delay == pytest.approx(0.5)
        assert delay >= EARLIER.latency_s
        np.testing.assert_array_equal(tr.beat_commands[j], tr.commands[k])


def test_default_loop_runs_each_command_over_its_own_beat():
    cfg = experiment_config()
    latency = cfg.loop.latency_s
    assert cfg.loop.sampling == "beat_start" and cfg.loop.command_effect == "on_arrival" and latency > 0
    tr = run_trial(Counter(), duration=6.0, initial_state=X0, measurement="exact")
    assert tr.info["loop"] == cfg.loop and tr.info["beat_phase"] == 0.0
    # fins still until the first command arrives, then beat k starts when command k arrives
    assert tr.beat_start[0] == 0.0 and tr.beat_period[0] == pytest.approx(latency)
    np.testing.assert_allclose(tr.beat_start[1:], tr.control_t + latency, atol=1e-12)
    np.testing.assert_array_equal(tr.beat_commands[1:], tr.commands)  # and runs command k
    assert np.all(tr.commands[0] == (0.0, 0.0, 1.0))  # the observer's warm-up: no command at t = 0


def test_open_loop_trial_is_the_plant():
    robot_cmd = Const()
    tr = run_trial(robot_cmd, duration=8.0, initial_state=X0, measurement="exact", loop=EARLIER)
    from fishlab.params import RobotParams

    r = RobotParams.paper()
    still, neutral = FinBeat(r.gamma0, 0.0, 0.5, 1.0), FinBeat(r.gamma0, 0.0, 1.0, 1.0)
    # still until the first beat start (0.5 s), a neutral beat (no valid estimate at t = 0: the
    # observer's warm-up), then the command of t = 1 s from 1.5 s on
    beats = [BeatPair(still, still), BeatPair(neutral, neutral)] + [robot_cmd.command.beats(r)] * 7
    ref_traj = simulate_plant(r, beats, X0)
    np.testing.assert_allclose(tr.state, ref_traj.at(tr.t), rtol=0, atol=1e-12)
    assert tr.effort() == pytest.approx(2 * math.radians(20) * 6.5)
    assert tr.state[-1, 3] > 0.003  # zeta = 3.5 pushes forward


def test_controller_sees_the_observer_estimate_not_the_truth():
    spy = Spy()
    instantaneous = EARLIER.with_values(sampling="beat_start")  # the estimate at the sample, as is
    tr = run_trial(spy, duration=5.0, seed=3, initial_state=X0, loop=instantaneous)
    assert len(spy.seen) == 4  # t = 1, ..., 4 s: none at t = 0, in the observer's warm-up
    for t, x_hat, ref in spy.seen:
        i = round(t * 30)
        assert tr.t[i] == pytest.approx(t)
        est = tr.estimate[i]
        np.testing.assert_allclose(x_hat[[0, 1, 3, 4, 5]], est[[0, 1, 3, 4, 5]], atol=0)
        # same heading up to a whole turn, on the branch nearest psi_r
        assert abs(math.remainder(x_hat[2] - est[2], 2 * math.pi)) < 1e-9
        assert abs(x_hat[2] - ref.psi_r) <= math.pi
        if t > 0:
            assert not np.allclose(x_hat[:2], tr.state[i, :2], atol=1e-6, rtol=0)  # camera noise
    # the measured poses carry the camera model's noise, some frames are dropped
    meas_err = tr.measured[:, :2] - tr.state[:, :2]
    ok = ~np.isnan(meas_err[:, 0])
    assert 1e-5 < np.std(meas_err[ok]) < 5e-3


def test_same_seed_same_trial_other_seed_other_start():
    a = run_trial(Const(), duration=4.0, seed=7)
    b = run_trial(Const(), duration=4.0, seed=7)
    c = run_trial(Const(), duration=4.0, seed=8)
    for name in ("initial_state", "state", "measured", "estimate", "commands"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert not np.array_equal(a.initial_state, c.initial_state)


def test_initial_conditions_are_similar():
    cfg = experiment_config()
    ref = paper_reference()
    rng = np.random.default_rng(0)
    draws = np.array([initial_state_near(ref, rng) for _ in range(2000)])
    start = ref.pose(0.0)
    assert np.std(draws[:, 0]) == pytest.approx(cfg.init_position_std, rel=0.1)
    assert np.std(draws[:, 2]) == pytest.approx(cfg.init_heading_std, rel=0.1)
    np.testing.assert_allclose(draws[:, :3].mean(axis=0), start, atol=3e-3)
    assert np.all(draws[:, 3:] == 0.0)


def test_plant_mismatch_changes_only_the_plant():
    from fishlab.params import RobotParams

    r = RobotParams.paper()
    a = run_trial(Const(), duration=6.0, initial_state=X0, measurement="exact", loop=EARLIER)
    b = run_trial(Const(), duration=6.0, initial_state=X0, measurement="exact", loop=EARLIER,
                  plant_robot=r.with_values(drag_coef=1.2 * r.drag_coef))  # fmt: skip
    assert a.state[-1, 3] > b.state[-1, 3] > 0  # more drag, slower


# --- metrics of trials and experiments -------------------------------------------------------------
def test_trial_metrics_and_experiment_summary():
    exp = compare({"slow": Const(math.radians(5), math.radians(5)), "fast": Const()}, trials=2,
                  duration=5.0, progress=False, reference=circle_reference())  # fmt: skip
    assert isinstance(exp, Experiment)
    summary = exp.summary()
    assert list(summary) == ["slow", "fast"]
    for name, trials in exp.trials.items():
        assert len(trials) == 2
        assert tuple(summary[name]) == METRIC_KEYS
        m = [tr.metrics() for tr in trials]
        for key in METRIC_KEYS:
            assert summary[name][key] == pytest.approx(np.mean([mi[key] for mi in m]))
        means = exp.means()[name]
        assert tuple(means) == METRIC_KEYS + EXTRA_METRIC_KEYS
        for key in means:
            assert means[key] == pytest.approx(np.mean([mi[key] for mi in m]), nan_ok=True)
        # trial i of every controller starts from the same initial condition
    np.testing.assert_array_equal(exp.trials["slow"][1].initial_state, exp.trials["fast"][1].initial_state)
    assert summary["fast"]["effort"] == pytest.approx(4 * summary["slow"]["effort"])
    tr = exp.trials["fast"][0]
    assert tr.metrics()["position_error_m"] == pytest.approx(np.mean(tr.position_error()))
    mean_deg = math.degrees(np.mean(tr.orientation_error()))
    assert tr.metrics()["orientation_error_deg"] == pytest.approx(mean_deg)
    t, e = exp.mean_curve("fast", "orientation")
    assert t.shape == e.shape == tr.t.shape


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"controller": "lqr"}, "controller must be"),
        ({"measurement": "sonar"}, "measurement"),
        ({"seed": -1}, "seed"),
        ({"duration": 0.0}, "duration"),
        ({"initial_state": [0.0, 1.0]}, "initial_state"),
        ({"scaling": "magic"}, "scaling"),
        ({"loop": "beat_average"}, "LoopOptions"),
        ({"initial_state": [-0.5, 0.6, 0.0, 0.0, 0.0, 0.0]}, "inside the tank walls"),
        ({"loop": EARLIER.with_values(latency_s=1.0)}, "latency = 1.0 s must be < the control period"),
    ],
)
def test_bad_arguments_raise(kwargs, match):
    args = {"controller": Const(), "duration": 2.0} | kwargs
    if "scaling" in kwargs:
        args["controller"] = "pid"
    with pytest.raises(ValueError, match=match):
        run_trial(**args)


# --- the real controllers and measurement chains -------------------------------------------------
@pytest.mark.parametrize("name", ["backstepping", "pid"])
def test_real_controllers_run_within_bounds(name):
    tr = run_trial(name, duration=15.0, seed=1)
    m = tr.metrics()
    steady = m.pop("steady_state_orientation_error_deg")
    assert math.isnan(steady)  # 15 s: shorter than the 40 s steady-state window
    assert all(math.isfinite(v) for v in m.values())
    assert np.all(tr.commands[:, :2] >= 0)
    assert np.all(tr.commands[:, :2] <= math.radians(40) + 1e-9)
    assert m["solve_time_s"] > 0


def test_rendered_frames_measurement():
    tr = run_trial(Const(), duration=0.5, initial_state=X0, measurement="frames", loop=EARLIER)
    ok = ~np.isnan(tr.measured[:, 0])
    assert ok.mean() > 0.9
    err = tr.measured[ok, :2] - tr.state[ok, :2]
    assert np.max(np.abs(err)) < 0.01
