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
    pipeline = cfg.pipeline_latency.total
    # the source is not compared
    assert DEFAULT == LoopOptions("beat_average", "beat_start", pipeline, True, True, "on_arrival")
    assert EARLIER == LoopOptions("instantaneous", "mid_beat", 0.35, False, False, "next_beat")
    assert len({DEFAULT, EARLIER, LoopOptions("beat_average", "beat_start", pipeline, True, True)}) == 2
    with pytest.raises(AttributeError):
        DEFAULT.walls = False  # frozen
    assert DEFAULT.with_values(walls=False).walls is False
    assert f"latency {pipeline:.3g} s on arrival" in DEFAULT.label()
    assert "latency 0.35 s at the next beat" in EARLIER.label()


def test_the_default_latency_is_the_pipelines_parts():
    from fishlab.hardware.link import Command, encode_command

    pipe = experiment_config().pipeline_latency
    parts = pipe.parts()
    from fishlab.identification.observer import CameraModel

    # the camera's delay is taken as one frame period at data/observer.toml's frame rate
    assert parts["camera"] == pytest.approx(1 / CameraModel.default().frame_rate, abs=1e-4)
    # the command frame on the wire is the encoder's, and crosses two 9600-baud serial lines
    frame = encode_command(Command(seq=65535, amp_right=0.7, amp_left=0.7, zeta=3.5, epoch=255))
    assert pipe.command_frame_bytes == len(frame)
    assert parts["radio"] == pytest.approx((2 * len(frame) + 3) * 10 / 9600 + 0.001)
    assert DEFAULT.latency_s == pytest.approx(sum(parts.values())) and 0.05 < DEFAULT.latency_s < 0.15


@pytest.mark.parametrize(("changes", "match"), [
    ({"feedback": "averaged"}, r"feedback = 'averaged' must be one of"),
    ({"sampling": "late"}, r"sampling = 'late' must be one of"),
    ({"latency_s": -0.1}, r"latency = -0.1 must be a finite number of seconds >= 0"),
    ({"latency_s": float("nan")}, "latency = nan"),
    ({"walls": 1}, r"walls = 1 must be true or false"),
    ({"command_effect": "later"}, r"command_effect = 'later' must be one of"),
    ({"sampling": "mid_beat"}, r"command_effect = 'on_arrival' needs sampling = 'beat_start'"),
])  # fmt: skip
def test_loop_options_validation(changes, match):
    with pytest.raises(ParameterError, match=match):
        DEFAULT.with_values(**changes)


@pytest.mark.parametrize(("old", "new", "match"), [
    ('sampling = "beat_start"', 'sampling = "end"', r"experiment.toml: \[loop\]: sampling = 'end' must be"),
    ('latency = "pipeline"', "latency = 1.5", r"\[loop\] latency = 1.5 s must be < \[timing\] control_"),
    ('latency = "pipeline"', 'latency = "fast"', r"\[loop\] latency = 'fast' must be a number of seconds or"),
    ("baud = 9600 ", "baud = 10.0 ", r"\[pipeline_latency\] baud = 10.0 .*300"),
    ("command_frame_bytes = 23 ", "command_frame_bytes = 23.5 ", r"command_frame_bytes = 23.5 must be"),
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


NEXT_BEAT = DEFAULT.with_values(command_effect="next_beat")


@pytest.mark.parametrize(("loop", "delay"), [
    (DEFAULT, DEFAULT.latency_s),                             # restarts the beat on arrival
    (DEFAULT.with_values(latency_s=0.0), 0.0),
    (DEFAULT.with_values(latency_s=0.35), 0.35),              # on arrival, whatever the latency
    (NEXT_BEAT, 1.0),                                         # waits for the next beat start
    (NEXT_BEAT.with_values(latency_s=0.35), 1.0),             # ... the same one-beat delay
    (NEXT_BEAT.with_values(latency_s=0.0), 0.0),
    (NEXT_BEAT.with_values(sampling="mid_beat", latency_s=0.0), 0.5),  # half a beat after the sample
    (EARLIER, 0.5),
])  # fmt: skip
def test_sampling_phase_and_latency(loop, delay):
    spy = Spy()
    tr = run = sim.run_trial(spy, duration=6.0, initial_state=X0, measurement="exact", loop=loop)
    assert run.info["beat_phase"] == (0.0 if loop.sampling == "beat_start" else 0.5)
    assert run.info["command_effect"] == loop.command_effect
    moving = tr.beat_commands[:, 0] > 0
    first = tr.beat_start[moving][0]
    t_first = spy.seen[0][0]  # the first step with a valid estimate (after the observer's warm-up)
    assert t_first == 1.0 and tr.control_t[0] == 0.0 and np.all(tr.commands[0] == (0.0, 0.0, 1.0))
    assert first == pytest.approx(t_first + delay)  # the first command takes effect after `delay`
    np.testing.assert_allclose(np.diff(tr.beat_start[moving]), 1.0)  # then whole beats
    assert tr.beat_start[moving][-1] + 1.0 >= 6.0 - 1e-9
    # the fins are still before it: one still interval up to the first beat
    assert np.all(tr.beat_commands[~moving, 0] == 0.0)


def test_a_command_arriving_within_a_beat_cuts_it():
    """On arrival, a command that comes mid-beat restarts the beat there (the firmware's rule)."""
    from fishlab.control.loop import Effect

    plant = sim._Plant(ROBOT, X0, 0.0, servo=SERVO)
    cmd = FinCommand(math.radians(20), math.radians(20), 3.0)
    plant.schedule(Effect(0.0, "on_arrival"), cmd)
    plant.schedule(Effect(1.3, "on_arrival"), FinCommand(math.radians(10), math.radians(10), 2.0))
    plant.advance(3.0)
    starts = [b[0] for b in plant.beats]
    periods = [b[1] for b in plant.beats]
    assert starts[:3] == [0.0, 1.0, 1.3] and periods[:2] == [1.0, pytest.approx(0.3)]
    assert starts[3] == pytest.approx(2.3)  # then whole beats from the arrival
    t, x = plant.trajectory()
    assert np.all(np.diff(t) > 0) and np.all(np.isfinite(x))
    assert t[np.searchsorted(t, 1.3)] == 1.3  # the cut is a sample of the trajectory
    # the next-beat rule waits for the running grid instead
    grid = sim._Plant(ROBOT, X0, 0.0)
    grid.schedule(Effect(0.0, "next_beat"), cmd)
    grid.schedule(Effect(1.3, "next_beat"), FinCommand(0.1, 0.1, 2.0))
    grid.advance(3.0)
    assert [b[0] for b in grid.beats][:3] == [0.0, 1.0, 2.0]


def _window(tr, t):
    window = (tr.t > t - 1.0 + 1e-9) & (tr.t <= t + 1e-9)
    ok = window & ~np.isnan(tr.estimate[:, 0])
    return window, tr.estimate[ok], tr.t[ok]


def test_controller_sees_the_beat_averaged_view():
    spy = Spy()
    tr = sim.run_trial(spy, duration=6.0, seed=2, initial_state=X0)
    assert tr.info["loop"].feedback == "beat_average"
    for t, x_hat in spy.seen:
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
        np.testing.assert_array_equal(tr.controller_input[round(t)], x_hat)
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
    instant = tr.estimate[[round(t * 30) for t, _ in spy.seen], 5]
    averaged = tr.controller_input[[round(t) for t, _ in spy.seen], 5]
    assert np.std(instant - averaged) > 0.0


def test_trial_metrics_report_walls_bound_and_scaling():
    tr = sim.run_trial(Spy(40.0), duration=30.0, seed=1, initial_state=[2.05, 0.6, 0.0, 0.0, 0.0, 0.0])
    m = tr.metrics()
    n = len(tr.commands)  # a constant 40 deg command at every step after the observer's warm-up
    assert m["fins_at_bound_fraction"] == (n - 1) / n and np.all(tr.commands[0] == (0.0, 0.0, 1.0))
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
    assert keys[10:] == [row.key for row in ab.SENSITIVITY]  # the sensitivity rows, one line each
    by = {c.key: c for c in cases}
    assert by["earlier"].loop == EARLIER and by["default"].loop == DEFAULT
    assert by["only_sampling"].loop == EARLIER.with_values(sampling="beat_start", latency_s=DEFAULT.latency_s,
                                                           command_effect="on_arrival")
    assert by["without_walls"].loop == DEFAULT.with_values(walls=False)
    assert by["paper_latency"].loop == DEFAULT.with_values(latency_s=results.PAPER_SOLVE_TIME_S)
    assert by["next_beat"].loop == DEFAULT.with_values(command_effect="next_beat")
    assert by["paper_latency_next_beat"].loop.command_effect == "next_beat"
    assert by["without_sampling"].loop == DEFAULT.with_values(
        sampling="mid_beat", latency_s=EARLIER.latency_s, command_effect="next_beat")
    assert by["boundary_pose"].loop == DEFAULT.with_values(feedback="beat_average_velocity")
    assert len(ab.ablation_cases(sensitivity=False)) == 10
    # each row's trials as specs: the PID's carry no scaling, so the scaling rows share them
    specs = {key: by[key].specs([1000, 1001], 30.0) for key in ("default", "servo_4v8", "unit_scaling",
                                                                 "fitted_scaling", "earlier")}
    assert specs["servo_4v8"]["backstepping"][0].servo_voltage == 4.8
    assert specs["servo_4v8"]["backstepping"][0].trial_kwargs()["servo"].supply_voltage == 4.8
    assert [s.scaling for s in specs["unit_scaling"]["backstepping"]] == ["unit", "unit"]
    assert specs["fitted_scaling"]["backstepping"][0].scaling == "fitted"
    assert specs["unit_scaling"]["pid"] == specs["fitted_scaling"]["pid"] == specs["default"]["pid"]
    assert dict(specs["default"]["backstepping"][0].loop) == {}
    assert specs["earlier"]["pid"][0].trial_kwargs()["loop"] == EARLIER
    assert [s.seed for s in specs["earlier"]["pid"]] == [1000, 1001]


def test_a_sensitivity_row_is_one_line(monkeypatch):
    row = ab.Sensitivity("no_walls_k1", "default loop without walls, K = 1", {"walls": False}, scaling="unit")
    monkeypatch.setattr(ab, "SENSITIVITY", (*ab.SENSITIVITY, row))
    case = ab.ablation_cases()[-1]
    assert (case.key, case.kind, case.loop, case.scaling) == ("no_walls_k1", "sensitivity",
                                                              DEFAULT.with_values(walls=False), "unit")


def test_ablation_runs_and_explains_the_claims(tmp_path):
    keys = ("earlier", "only_walls", "default", "without_feedback")
    cases = [c for c in ab.ablation_cases() if c.key in keys]
    seeds = (1000, 1001)
    rows = ab.run_ablation(cases, seeds, duration=4.0, scheduler="serial", cache=tmp_path)
    assert [r.case.key for r in rows] == ["earlier", "only_walls", "default", "without_feedback"]
    flat = ab.ablation_table_rows(rows)
    assert len(flat) == 8 and {r["controller"] for r in flat} == {"backstepping", "pid"}
    table = tables.ablation_markdown(flat, "Loop ablation")
    assert table.count("| earlier loop (LoopOptions.paper_literal()) |") == 2
    assert "| all changes (the default loop) | 2 |" in tables.ablation_status_markdown(rows, "statuses")
    assert flat[0]["saturated"] == rows[0].means["backstepping"]["fins_at_bound_fraction"]
    for r in rows:
        assert set(r.claims) == set(results._TEXT) == set(r.decisions)
        assert r.seeds == seeds and r.trials == 2 and r.duration == 4.0
        assert 0.0 <= r.means["backstepping"]["fins_at_bound_fraction"] <= 1.0
        for key, d in r.decisions.items():  # the row's status is the uncertainty rule's on its trials
            assert r.status(key) == d.status and d.n == 2
            same = math.isclose(d.backstepping_mean, r.claims[key][0], rel_tol=1e-12)
            assert same or key in ("heading_steps", "steady_state")  # their windows: NaN on 4 s trials
    assert rows[0].outside_tank["backstepping"] >= 0.0 and rows[2].outside_tank["pid"] == 0.0  # walls
    exp = sim.compare(trials=2, seed=seeds[0], duration=4.0, progress=False)
    from fishlab.experiment.claims_study import experiment_rows

    known = experiment_rows(exp)
    again = ab.run_ablation(cases[2:3], seeds, duration=4.0, scheduler="serial", cache=False,
                            known={"default": known})
    for name in ("backstepping", "pid"):  # the same seeds: the in-process experiment is the sweep's row
        for key, value in again[0].means[name].items():
            other = rows[2].means[name][key]
            assert key == "solve_time_s" or value == other or (math.isnan(value) and math.isnan(other))
    with pytest.raises(ValueError, match="do not match"):
        ab.run_ablation(cases[:1], (1000, 1002), duration=4.0, known={"earlier": known})
    claims = results.paper_claims(exp, ablation=rows)
    for c in claims.values():
        assert c.ablation.startswith("earlier loop: ")
        assert "default loop: " in c.ablation
        for key in c.flipped_by:
            assert key in {"only_walls", "without_feedback"}
            ref = rows[0] if key == "only_walls" else rows[2]
            flipped = next(r for r in rows if r.case.key == key)
            assert flipped.status(c.key) != ref.status(c.key)
    with pytest.raises(ValueError, match="no 'earlier' row"):
        results.paper_claims(exp, ablation=rows[2:])
