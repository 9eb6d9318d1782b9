"""The loop's fidelity pieces: tank walls, servos, beat-averaged feedback, beat-synchronous sampling,
LoopOptions, the fins-at-bound metric and the loop ablation (docs/design.md, decisions 7 and 9)."""

import math
from dataclasses import replace

import numpy as np
import pytest

from fishlab.control.common import FinCommand
from fishlab.experiment import ablation as ab
from fishlab.experiment import claims as results
from fishlab.experiment import simulation as sim
from fishlab.fins import fin_angle
from fishlab.metrics import fins_at_bound_fraction
from fishlab.model import BeatPair, ServoParams, WallParams, inside_tank, simulate_plant, wall_contact_time
from fishlab.params import ParameterError, RobotParams, data_path
from fishlab.settings import ExperimentConfig, LoopOptions, experiment_config
from fishlab.viz import tables

ROBOT = RobotParams.paper()
WALLS = WallParams.default(ROBOT)
SERVO = ServoParams.default()
EARLIER = LoopOptions.paper_literal()
DEFAULT = LoopOptions.default()


def full_ahead(zeta=3.5, amplitude_deg=40.0):
    beat = ROBOT.beat(math.radians(amplitude_deg), zeta)
    return BeatPair(beat, beat)


class Spy:
    """Records what the controller is given; a constant command."""

    def __init__(self, amplitude_deg=20.0):
        self.command = FinCommand(math.radians(amplitude_deg), math.radians(amplitude_deg), 3.0)

    def reset(self):
        self.seen = []

    def step(self, t, measured_state, reference):
        self.seen.append((t, np.array(measured_state, dtype=float)))
        return self.command


# --- tank walls ----------------------------------------------------------------------------------
def test_wall_parameters_come_from_the_files():
    cfg = experiment_config()
    assert (WALLS.x_min, WALLS.x_max, WALLS.y_min, WALLS.y_max) == (0.0, cfg.tank_length, 0.0, cfg.tank_width)
    assert WALLS.radius == 0.5 * ROBOT.body_length >= ROBOT.fin_offset + ROBOT.fin_span  # fins inside
    assert WALLS.damping == pytest.approx(2.0 * math.sqrt(WALLS.stiffness * ROBOT.m1))


@pytest.mark.parametrize(("start", "psi", "zeta"), [
    ((2.0, 0.6), 0.0, 3.5),            # forward into the right wall
    ((0.3, 0.6), 0.0, 1 / 3.5),        # backward into the left wall
    ((1.1, 0.9), math.pi / 2, 3.5),    # forward into the far wall
    ((2.0, 0.25), -math.pi / 4, 3.5),  # into the corner at 45 deg
])  # fmt: skip
def test_the_body_never_leaves_the_tank(start, psi, zeta):
    x0 = [start[0], start[1], psi, 0.0, 0.0, 0.0]
    pairs = [full_ahead(zeta)] * 60
    free = simulate_plant(ROBOT, pairs, x0)
    walled = simulate_plant(ROBOT, pairs, x0, walls=WALLS)
    assert not np.all(inside_tank(free.x[:, :2], WALLS, WALLS.radius))  # without walls it swims through
    assert np.all(np.isfinite(walled.x))
    assert np.all(inside_tank(walled.x[:, :2], WALLS))  # the centre never leaves the tank
    # and the contact circle penetrates a wall by a few mm at most
    assert np.all(inside_tank(walled.x[:, :2], WALLS, WALLS.radius - 0.005))
    # pressed on by the power strokes, lifted off a few mm by the recovery strokes
    assert wall_contact_time(walled.t, walled.x, WALLS) > 3.0
    assert np.max(np.abs(walled.x[:, 3:5])) < 0.1  # no bounce, no blow-up
    late = walled.t > 40.0  # it stays at the wall
    assert np.all(~inside_tank(walled.x[late, :2], WALLS, WALLS.radius + 0.02))


def test_contact_time_is_counted_and_zero_in_open_water():
    x0 = [1.15, 0.6, 0.0, 0.0, 0.0, 0.0]
    still = simulate_plant(ROBOT, [BeatPair.still(ROBOT)] * 10, x0, walls=WALLS)
    assert wall_contact_time(still.t, still.x, WALLS) == 0.0
    free = simulate_plant(ROBOT, [full_ahead()] * 10, x0)
    walled = simulate_plant(ROBOT, [full_ahead()] * 10, x0, walls=WALLS)
    np.testing.assert_array_equal(free.x, walled.x)  # walls change nothing away from them
    # by hand: the intervals whose start has the centre within one radius of a wall
    traj = simulate_plant(ROBOT, [full_ahead()] * 40, [2.0, 0.6, 0.0, 0.0, 0.0, 0.0], walls=WALLS)
    near = (WALLS.x_max - traj.x[:-1, 0]) < WALLS.radius
    assert wall_contact_time(traj.t, traj.x, WALLS) == pytest.approx(np.sum(np.diff(traj.t)[near]))
    with pytest.raises(ValueError):
        wall_contact_time([0.0], [[1.0, 0.5]], WALLS)


def test_wall_friction_opposes_sliding_and_spinning():
    # sliding along the near wall (y = 0) while pressed onto it: friction slows the slide
    x0 = [1.0, WALLS.radius - 0.002, 0.0, 0.02, 0.0, 0.0]
    rub = simulate_plant(ROBOT, [BeatPair.still(ROBOT)] * 2, x0, walls=WALLS)
    slick = simulate_plant(ROBOT, [BeatPair.still(ROBOT)] * 2, x0,
                           walls=replace(WALLS, friction=0.0))  # fmt: skip
    assert rub.final[0] < slick.final[0]
    assert slick.final[1] > WALLS.radius - 0.002  # pushed out along the normal


# --- servos ----------------------------------------------------------------------------------------
def test_servo_parameters_from_the_datasheet():
    assert SERVO.supply_voltage == 6.0
    assert SERVO.rate_limit == pytest.approx(math.radians(60) / 0.14)
    low = ServoParams.default(supply_voltage=4.8)
    assert low.rate_limit == pytest.approx(math.radians(60) / 0.17)
    mid = ServoParams.default(supply_voltage=5.4)
    assert mid.rate_limit == pytest.approx(math.radians(60) / 0.155)
    with pytest.raises(ParameterError, match=r"plant.toml: \[servo\] supply_voltage = 7.4 must lie in"):
        ServoParams.default(supply_voltage=7.4)


def test_servo_model_path_validation(tmp_path):
    text = data_path("plant.toml").read_text()
    bad = tmp_path / "plant.toml"
    bad.write_text(text.replace("seconds_per_60deg_at_4v8 = 0.17", "seconds_per_60deg_at_4v8 = -0.17"))
    with pytest.raises(ParameterError, match=r"\[servo\] seconds_per_60deg_at_4v8 = -0.17 must be > 0"):
        ServoParams.default(bad)
    bad.write_text(text.replace("stiffness = 200.0", "stiffness = 0.0"))
    with pytest.raises(ParameterError, match=r"\[walls\] stiffness = 0.0 must be > 0"):
        WallParams.default(ROBOT, path=bad)
    bad.write_text(text.replace("tracking_gain = 200.0", "tracking_gain = 5000.0"))
    with pytest.raises(ParameterError, match=r"\[servo\] tracking_gain = 5000.0 must be > 0 and <= 1000 1/s"):
        ServoParams.default(bad)


def test_servo_never_exceeds_its_rate_and_follows_eq9_when_slow():
    # 40 deg at zeta = 3.5: eq. (9)'s power stroke peaks at 9.9 rad/s > 7.5 rad/s
    fast = full_ahead()
    peak = fast.right.gammaA * math.pi * (fast.right.zeta + 1.0) / fast.right.period
    assert peak > SERVO.rate_limit
    traj = simulate_plant(ROBOT, [fast] * 5, np.zeros(6), servo=SERVO)
    rate = np.abs(np.diff(traj.fins, axis=0)) / np.diff(traj.t)[:, None]
    assert rate.max() <= SERVO.rate_limit * (1 + 1e-9)
    assert rate.max() >= SERVO.rate_limit * (1 - 1e-6)  # and it is reached
    # 15 deg at zeta = 2: 1.4 rad/s at most, the servo reproduces eq. (9) (to the RK4 error, 1e-6 rad)
    slow = BeatPair(ROBOT.beat(math.radians(15), 2.0), ROBOT.beat(math.radians(10), 2.0))
    traj = simulate_plant(ROBOT, [slow] * 3, np.zeros(6), servo=SERVO)
    np.testing.assert_allclose(traj.fins[:, 0], fin_angle(traj.t, slow.right), atol=1e-6)
    np.testing.assert_allclose(traj.fins[:, 1], fin_angle(traj.t, slow.left), atol=1e-6)
    plain = simulate_plant(ROBOT, [slow] * 3, np.zeros(6))
    assert plain.fins is None
    np.testing.assert_allclose(traj.x, plain.x, rtol=0, atol=1e-5)  # the same motion


def test_servo_slews_across_the_restart_of_eq9():
    # a 40 deg beat ends at gamma_0 - 40 deg; the next, 10 deg, beat starts at gamma_0 - 10 deg
    ten = ROBOT.beat(math.radians(10), 2.0)
    big, small = full_ahead(2.0), BeatPair(ten, ten)
    traj = simulate_plant(ROBOT, [big, small], np.zeros(6), servo=SERVO)
    start = np.searchsorted(traj.t, 1.0)
    assert traj.fins[start, 0] == pytest.approx(ROBOT.gamma0 - math.radians(40), abs=1e-6)
    jump = math.radians(30)
    t_slew = jump / SERVO.rate_limit  # 70 ms at 7.5 rad/s
    i = np.searchsorted(traj.t, 1.0 + 0.5 * t_slew)
    # half-way through the slew the fin has moved at the rate limit, ahead of eq. (9)
    moved = traj.fins[i, 0] - traj.fins[start, 0]
    assert moved == pytest.approx(SERVO.rate_limit * (traj.t[i] - 1.0), rel=1e-6)
    later = traj.t > 1.0 + 2 * t_slew + 0.1
    np.testing.assert_allclose(traj.fins[later, 0], fin_angle(traj.t[later] - 1.0, small.right), atol=1e-6)


# --- LoopOptions --------------------------------------------------------------------------------------
def test_loop_options_are_frozen_hashable_and_from_the_file():
    cfg = experiment_config()
    assert cfg.loop == DEFAULT and cfg.loop_paper_literal == EARLIER
    assert DEFAULT == LoopOptions("beat_average", "beat_start", 0.0, True, True)  # source not compared
    assert EARLIER == LoopOptions("instantaneous", "mid_beat", 0.35, False, False)
    assert len({DEFAULT, EARLIER, LoopOptions("beat_average", "beat_start", 0, True, True)}) == 2
    with pytest.raises(AttributeError):
        DEFAULT.walls = False  # frozen
    assert DEFAULT.with_values(walls=False).walls is False
    assert "latency 0 s" in DEFAULT.label()


@pytest.mark.parametrize(("changes", "match"), [
    ({"feedback": "averaged"}, r"feedback = 'averaged' must be one of"),
    ({"sampling": "late"}, r"sampling = 'late' must be one of"),
    ({"latency_s": -0.1}, r"latency = -0.1 must be a finite number of seconds >= 0"),
    ({"latency_s": float("nan")}, "latency = nan"),
    ({"walls": 1}, r"walls = 1 must be true or false"),
])  # fmt: skip
def test_loop_options_validation(changes, match):
    with pytest.raises(ParameterError, match=match):
        DEFAULT.with_values(**changes)


@pytest.mark.parametrize(("old", "new", "match"), [
    ('sampling = "beat_start"', 'sampling = "end"', r"experiment.toml: \[loop\]: sampling = 'end' must be"),
    ("latency = 0.0 ", "latency = 1.5 ", r"\[loop\] latency = 1.5 s must be < \[timing\] control_period"),
    ("walls = true ", 'walls = "yes" ', r"\[loop\] walls = 'yes' has type str, expected bool"),
    ("latency = 0.35 ", "latency = -1.0 ", r"\[loop_paper_literal\]: latency = -1.0 must be"),
])  # fmt: skip
def test_loop_file_errors_name_file_key_and_bound(tmp_path, old, new, match):
    text = data_path("experiment.toml").read_text()
    assert old in text
    bad = tmp_path / "experiment.toml"
    bad.write_text(text.replace(old, new, 1))
    with pytest.raises(ParameterError, match=match):
        ExperimentConfig.from_toml(bad)


def test_beat_start_sampling_needs_whole_beats():
    DEFAULT.check_timing(2.0, 1.0)
    EARLIER.check_timing(1.5, 1.0)  # mid-beat sampling does not care
    with pytest.raises(ParameterError, match="whole number of beat periods"):
        DEFAULT.check_timing(1.5, 1.0)
    with pytest.raises(ParameterError, match="must be < the control period"):
        EARLIER.check_timing(0.3, 1.0)


# --- the loop in a trial ---------------------------------------------------------------------------
X0 = np.array([1.0, 0.6, 0.3, 0.0, 0.0, 0.0])


@pytest.mark.parametrize(("loop", "delay"), [
    (DEFAULT, 0.0),                                           # beat start, no latency
    (DEFAULT.with_values(latency_s=0.35), 1.0),               # beat start: waits for the next beat
    (DEFAULT.with_values(sampling="mid_beat"), 0.5),          # half a beat after the sample
    (EARLIER, 0.5),
])  # fmt: skip
def test_sampling_phase_and_latency(loop, delay):
    spy = Spy()
    tr = run = sim.run_trial(spy, duration=6.0, initial_state=X0, measurement="exact", loop=loop)
    assert run.info["beat_phase"] == (0.0 if loop.sampling == "beat_start" else 0.5)
    moving = tr.beat_commands[:, 0] > 0
    first = tr.beat_start[moving][0]
    assert first == pytest.approx(delay)  # the first command (t = 0) takes effect after `delay`
    np.testing.assert_allclose(np.diff(tr.beat_start[moving]), 1.0)  # then whole beats
    assert tr.beat_start[moving][-1] + 1.0 >= 6.0 - 1e-9


def _window(tr, t):
    window = (tr.t > t - 1.0 + 1e-9) & (tr.t <= t + 1e-9)
    ok = window & ~np.isnan(tr.estimate[:, 0])
    return window, tr.estimate[ok], tr.t[ok]


def test_controller_sees_the_beat_averaged_view():
    spy = Spy()
    tr = sim.run_trial(spy, duration=6.0, seed=2, initial_state=X0)
    assert tr.info["loop"].feedback == "beat_average"
    for k, (t, x_hat) in enumerate(spy.seen):
        window, est, times = _window(tr, t)
        mean = est.mean(axis=0)
        np.testing.assert_allclose(x_hat[3:], mean[3:], rtol=1e-12, atol=1e-15)  # the beat's mean velocity
        # the pose: the beat's mean, advanced from the frames' mean time to t with those velocities
        dt = t - times.mean()
        assert abs(math.remainder(x_hat[2] - (mean[2] + mean[5] * dt), 2 * math.pi)) < 1e-12
        psi = mean[2] + 0.5 * mean[5] * dt
        vX = math.cos(psi) * mean[3] - math.sin(psi) * mean[4]
        vY = math.sin(psi) * mean[3] + math.cos(psi) * mean[4]
        np.testing.assert_allclose(x_hat[:2], mean[:2] + dt * np.array([vX, vY]), rtol=0, atol=1e-12)
        np.testing.assert_array_equal(tr.controller_input[k], x_hat)
        if t >= 1.0:
            assert window.sum() == 30 and dt == pytest.approx(14.5 / 30)  # one beat of 30 Hz frames
        else:
            np.testing.assert_allclose(x_hat[:2], tr.estimate[0, :2], atol=0)  # only the first frame


def test_beat_average_velocity_keeps_the_pose_at_the_sample():
    spy = Spy()
    tr = sim.run_trial(spy, duration=4.0, seed=2, initial_state=X0,
                       loop=DEFAULT.with_values(feedback="beat_average_velocity"))  # fmt: skip
    for t, x_hat in spy.seen:
        _, est, _ = _window(tr, t)
        np.testing.assert_allclose(x_hat[3:], est[:, 3:].mean(axis=0), rtol=1e-12, atol=1e-15)
        np.testing.assert_array_equal(x_hat[:2], tr.estimate[round(t * 30), :2])
    # the averaged yaw rate is the mean over the beat, not the wag at the sample
    instant = tr.estimate[[round(t * 30) for t, _ in spy.seen[1:]], 5]
    averaged = tr.controller_input[1:, 5]
    assert np.std(instant - averaged) > 0.0


def test_trial_metrics_report_walls_bound_and_scaling():
    tr = sim.run_trial(Spy(40.0), duration=30.0, seed=1, initial_state=[2.05, 0.6, 0.0, 0.0, 0.0, 0.0])
    m = tr.metrics()
    assert m["fins_at_bound_fraction"] == 1.0  # a constant 40 deg command
    assert m["wall_contact_s"] > 1.0 and m["wall_contact_s"] == tr.wall_contact_s
    assert np.all(inside_tank(tr.state[:, :2], tr.info["walls"]))
    assert tr.info["scaling_kind"] == "controller" and tr.info["servo"] == SERVO
    off = sim.run_trial(Spy(40.0), duration=30.0, seed=1, initial_state=[2.05, 0.6, 0.0, 0.0, 0.0, 0.0],
                        loop=EARLIER)  # fmt: skip
    assert off.metrics()["wall_contact_s"] == 0.0 and off.info["walls"] is None
    assert np.any(~inside_tank(off.state[:, :2], WALLS))
    assert sim.run_trial(Spy(10.0), duration=3.0, initial_state=X0).metrics()["fins_at_bound_fraction"] == 0.0


def test_fins_at_bound_fraction():
    b = math.radians(40)
    tol = math.radians(0.1)
    assert fins_at_bound_fraction([b, 0.0, b - 2 * tol, 0.1], [0.0, b - 0.5 * tol, 0.0, 0.2], b, tol) == 0.5
    with pytest.raises(ValueError):
        fins_at_bound_fraction([], [], b, tol)


def test_scaling_has_no_silent_fallback(monkeypatch):
    def broken(*args):
        raise ModuleNotFoundError("no scaling")

    import fishlab.scaling.choice

    monkeypatch.setattr(fishlab.scaling.choice, "controller_scaling", broken)
    with pytest.raises(ModuleNotFoundError):
        sim.resolve_scaling("identified")
    assert sim.resolve_scaling("unit") == (None, "K = 1 (unscaled)")
    assert sim.scaling_kind("identified") == "identified" and sim.scaling_kind(None) == "unit"
    assert sim.scaling_kind("fitted") == "fitted"
    with pytest.raises(ValueError, match="scaling must be"):
        sim.scaling_kind("validated")


def test_identified_scaling_is_the_validated_one_and_fitted_is_the_raw_fit():
    from fishlab.scaling import controller_scaling, default_scaling

    used, text = sim.resolve_scaling("identified")
    assert used is controller_scaling() and "K_m = 1" in text
    fitted, text = sim.resolve_scaling("fitted")
    assert fitted is default_scaling() and "fitted" in text
    assert used.coefficients[:2] == fitted.coefficients[:2] and used.coefficients[2] != fitted.coefficients[2]


def test_named_controllers_record_their_scaling():
    tr = sim.run_trial("backstepping", duration=3.0, scaling="unit")
    assert tr.info["scaling_kind"] == "unit"
    assert sim.run_trial("pid", duration=3.0).info["scaling_kind"] == "none"


# --- the ablation ---------------------------------------------------------------------------------------
def test_ablation_cases():
    cases = ab.ablation_cases()
    keys = [c.key for c in cases]
    assert keys[:6] == ["earlier", "only_feedback", "only_sampling", "only_walls", "only_servo", "default"]
    assert keys[6:10] == [f"without_{k}" for k in ab.CHANGES]
    by = {c.key: c for c in cases}
    assert by["earlier"].loop == EARLIER and by["default"].loop == DEFAULT
    assert by["only_sampling"].loop == EARLIER.with_values(sampling="beat_start", latency_s=DEFAULT.latency_s)
    assert by["without_walls"].loop == DEFAULT.with_values(walls=False)
    assert by["latency_one_beat"].loop.latency_s == EARLIER.latency_s
    assert by["servo_4v8"].run_kwargs()["servo"].supply_voltage == 4.8
    assert by["unit_scaling"].run_kwargs()["scaling"] == "unit"
    assert by["fitted_scaling"].run_kwargs()["scaling"] == "fitted"
    assert by["boundary_pose"].loop == DEFAULT.with_values(feedback="beat_average_velocity")
    assert len(ab.ablation_cases(sensitivity=False)) == 10


def test_ablation_runs_and_explains_the_claims():
    keys = ("earlier", "only_walls", "default", "without_feedback")
    cases = [c for c in ab.ablation_cases() if c.key in keys]
    rows = ab.run_ablation(cases, trials=1, duration=4.0)
    assert [r.case.key for r in rows] == ["earlier", "only_walls", "default", "without_feedback"]
    flat = ab.ablation_table_rows(rows)
    assert len(flat) == 8 and {r["controller"] for r in flat} == {"backstepping", "pid"}
    table = tables.ablation_markdown(flat, "Loop ablation")
    assert table.count("| earlier loop (LoopOptions.paper_literal()) |") == 2
    assert flat[0]["saturated"] == rows[0].means["backstepping"]["fins_at_bound_fraction"]
    for r in rows:
        assert set(r.claims) == set(results._TEXT)
        assert 0.0 <= r.means["backstepping"]["fins_at_bound_fraction"] <= 1.0
        assert r.scaling_kinds == {"backstepping": ("identified",), "pid": ("none",)}
    exp = sim.compare(trials=1, duration=4.0, progress=False)
    again = ab.run_ablation(cases[2:3], trials=1, duration=4.0, known={"default": exp})
    for name in ("backstepping", "pid"):  # the same seeds: the known experiment is the default row
        for key, value in again[0].means[name].items():
            other = rows[2].means[name][key]
            assert key == "solve_time_s" or value == other or (math.isnan(value) and math.isnan(other))
    with pytest.raises(ValueError, match="does not match"):
        ab.run_ablation(cases[:1], trials=1, duration=4.0, known={"earlier": exp})
    claims = results.paper_claims(exp, ablation=rows)
    for c in claims.values():
        assert c.ablation.startswith("earlier loop: ")
        assert "default loop: " in c.ablation
        for key in c.flipped_by:
            assert key in {"only_walls", "without_feedback"}
    with pytest.raises(ValueError, match="no 'earlier' row"):
        results.paper_claims(exp, ablation=rows[2:])
