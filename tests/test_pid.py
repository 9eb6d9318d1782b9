"""Tests of the PID baseline (section IV-B): gains file, signs, saturation, anti-windup, analysis."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fishlab.control import PID, FinCommand, PIDGains
from fishlab.control.pid import pid_errors
from fishlab.control.pid_analysis import (
    GAIN_UNITS,
    closed_loop_averaged,
    closed_loop_poles,
    describing_function_damping,
    heading_loop,
    heading_plant,
    limit_cycle,
    limit_cycle_amplitude,
    linearize,
    pid_plants,
    pid_transfer_function,
    stabilising_yaw_damping,
    straight_line_run,
    swimming_point,
    turn_rate_damping,
    ultimate_gain,
    ziegler_nichols,
    zn_comparison,
)
from fishlab.model import averaged_rhs, fin_inputs
from fishlab.params import ParameterError, RobotParams
from fishlab.reference import ReferenceSample, piecewise_reference

ROBOT = RobotParams.paper()
AMAX = ROBOT.amplitude_max

GOOD_TOML = """
[distance]
kp = 3.06
ki = 0.02
kd = 0.15

[heading]
kp = 3.06
ki = 0.15
kd = 0.1
"""


def point(X_r, Y_r, t=0.0):
    """A reference sample that only fixes the point (the PID reads nothing else)."""
    return ReferenceSample(t, X_r, Y_r, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


def state(X=0.0, Y=0.0, psi=0.0):
    return np.array([X, Y, psi, 0.0, 0.0, 0.0])


# --- gains -----------------------------------------------------------------------------------
def test_paper_gains():
    g = PIDGains.paper()
    assert (g.KP1, g.KP2, g.KI1, g.KI2, g.KD1, g.KD2) == (3.06, 3.06, 0.02, 0.15, 0.15, 0.1)
    assert g.channel(1) == (3.06, 0.02, 0.15)
    assert g.channel(2) == (3.06, 0.15, 0.1)
    with pytest.raises(ValueError):
        g.channel(3)


def test_gains_from_toml_roundtrip(tmp_path):
    path = tmp_path / "g.toml"
    path.write_text(GOOD_TOML)
    g = PIDGains.from_toml(path)
    assert replace(g, source="x") == replace(PIDGains.paper(), source="x")


@pytest.mark.parametrize(
    ("old", "new", "words"),
    [
        ("kd = 0.1\n", "", ["missing", "kd"]),  # missing key in [heading]
        ("ki = 0.02\n", "ki = 0.02\nkf = 1.0\n", ["unknown", "kf"]),
        ("kp = 3.06\nki = 0.15", "kp = -3.06\nki = 0.15", ["kp", "KP2", ">= 0"]),
        ("ki = 0.02", 'ki = "0.02"', ["ki", "number"]),
        ("[heading]", "[steering]", ["steering"]),
    ],
)
def test_bad_gains_file_names_key(tmp_path, old, new, words):
    path = tmp_path / "bad.toml"
    assert old in GOOD_TOML
    path.write_text(GOOD_TOML.replace(old, new, 1))
    with pytest.raises(ParameterError) as info:
        PIDGains.from_toml(path)
    message = str(info.value)
    assert str(path) in message
    for word in words:
        assert word in message


def test_gains_validate_directly():
    with pytest.raises(ParameterError, match="KI1"):
        PIDGains(1.0, 1.0, math.nan, 0.0, 0.0, 0.0)
    with pytest.raises(ParameterError, match="KD2"):
        PIDGains(1.0, 1.0, 0.0, 0.0, 0.0, -1e-3)


# --- geometry and signs ------------------------------------------------------------------------
def test_errors_geometry():
    r_e, phi_e, proj = pid_errors(state(), 3.0, 4.0)
    assert (r_e, proj) == (5.0, 3.0)
    assert phi_e == pytest.approx(math.atan2(4.0, 3.0))
    # behind and slightly left: mirror reads the angle from the tail, literal from the nose
    r_e, phi_e, proj = pid_errors(state(), -1.0, 0.1)
    assert proj == -1.0 and phi_e == pytest.approx(-math.atan(0.1))
    _, phi_lit, _ = pid_errors(state(), -1.0, 0.1, backward="literal")
    assert phi_lit == pytest.approx(math.pi - math.atan(0.1))
    # heading far from the principal range changes nothing
    a = pid_errors(state(0.2, 0.1, 0.3), 1.0, 1.0)
    b = pid_errors(state(0.2, 0.1, 0.3 + 40 * math.pi), 1.0, 1.0)
    assert a == pytest.approx(b, abs=1e-9)
    # on the point: defined, no pi from atan2(0, -0)
    assert pid_errors(state(0.5, 0.5, 1.0), 0.5, 0.5) == (0.0, 0.0, 0.0)


def test_zeta_by_projection():
    ahead = PID(ROBOT).step(0.0, state(psi=0.5), point(math.cos(0.5), math.sin(0.5)))
    assert ahead.zeta == ROBOT.zeta_max
    behind = PID(ROBOT).step(0.0, state(psi=0.5), point(-math.cos(0.5), -math.sin(0.5)))
    assert behind.zeta == ROBOT.zeta_min


def test_target_left_gives_more_right_amplitude():
    cmd = PID(ROBOT).step(0.0, state(), point(0.1, 0.03))
    assert cmd.gamma_AR > cmd.gamma_AL
    assert fin_inputs(cmd.beats(ROBOT), ROBOT)[2] > 0  # right-fin thrust turns the robot left
    cmd = PID(ROBOT).step(0.0, state(), point(0.1, -0.03))
    assert cmd.gamma_AL > cmd.gamma_AR


def test_commands_push_towards_the_point():
    """Ahead: forward thrust; behind: backward thrust; and in both regimes the yaw moment turns
    the swimming direction (nose or tail) towards the point: sign(u3) = sign(phi_e)."""
    rng = np.random.default_rng(4)
    checked = 0
    for _ in range(400):
        X, Y, psi = rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(-10, 10)
        bearing, dist = rng.uniform(-math.pi, math.pi), rng.uniform(0.01, 0.2)
        if abs(abs(bearing) - math.pi / 2) < 0.05 or abs(math.sin(bearing)) < 0.02:
            continue  # abeam (regime switch) or dead ahead/astern (no turn wanted)
        ref = point(X + dist * math.cos(psi + bearing), Y + dist * math.sin(psi + bearing))
        pid = PID(ROBOT)
        cmd = pid.step(0.0, state(X, Y, psi), ref)
        u = fin_inputs(cmd.beats(ROBOT), ROBOT)
        rec = pid.history[-1]
        assert np.sign(u[0]) == np.sign(math.cos(bearing))
        if cmd.gamma_AR != cmd.gamma_AL:
            assert np.sign(u[2]) == np.sign(rec.phi_e)
            checked += 1
    assert checked > 200


def test_literal_mode_uses_ray_angle():
    pid = PID(ROBOT, backward="literal")
    cmd = pid.step(0.0, state(), point(-0.1, 0.01))
    rec = pid.history[-1]
    assert rec.phi_e == pytest.approx(math.pi - math.atan(0.1))
    assert cmd.zeta == ROBOT.zeta_min
    assert cmd.gamma_AR > cmd.gamma_AL  # u_p2 > 0 with s = +1 always


# --- saturation, finiteness, determinism --------------------------------------------------
finite = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False, allow_infinity=False)


@settings(max_examples=150, deadline=None)
@given(
    steps=st.lists(st.tuples(finite, finite, finite, finite, finite), min_size=1, max_size=8),
    mode=st.sampled_from(["mirror", "literal"]),
    aw=st.sampled_from(["clamp", "none"]),
)
def test_bounds_and_no_nan(steps, mode, aw):
    pid = PID(ROBOT, backward=mode, anti_windup=aw)
    for k, (X, Y, psi, X_r, Y_r) in enumerate(steps):
        cmd = pid.step(float(k), np.array([X, Y, psi, 0.1, -0.2, 0.3]), point(X_r, Y_r))
        assert isinstance(cmd, FinCommand)
        assert 0.0 <= cmd.gamma_AR <= AMAX and 0.0 <= cmd.gamma_AL <= AMAX
        assert cmd.zeta in (ROBOT.zeta_min, ROBOT.zeta_max)
        rec = pid.history[-1]
        values = [rec.r_e, rec.phi_e, rec.u_p1, rec.u_p2, rec.integral_1, rec.integral_2]
        assert all(math.isfinite(v) for v in values)
        assert abs(rec.phi_e) <= (math.pi / 2 if mode == "mirror" else math.pi) + 1e-12
    assert len(pid.solve_times) == len(steps) == len(pid.history)
    assert all(t >= 0 for t in pid.solve_times)


def test_bad_input_raises():
    pid = PID(ROBOT)
    with pytest.raises(ValueError):
        pid.step(0.0, np.array([0, 0, math.nan, 0, 0, 0]), point(1, 1))
    with pytest.raises(ValueError):
        pid.step(0.0, np.zeros(5), point(1, 1))
    with pytest.raises(ValueError):
        pid.step(0.0, np.zeros(6), point(math.inf, 1))
    with pytest.raises(ValueError):
        pid.step(0.0, np.array([-1e308, 0, 0, 0, 0, 0]), point(1e308, 0))  # distance overflows
    with pytest.raises(ValueError):
        pid.step(0.0, np.zeros(6), (1.0, 1.0))
    for kwargs in ({"sample_time": 0.0}, {"anti_windup": "magic"}, {"backward": "reverse"}):
        with pytest.raises(ValueError):
            PID(ROBOT, **kwargs)


def _run(pid, seed=1, n=40):
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n):
        s = rng.normal(0, 0.3, 6)
        out.append(pid.step(float(k), s, point(*rng.normal(0, 0.3, 2))))
    return [(c.gamma_AR, c.gamma_AL, c.zeta) for c in out]


def test_deterministic_and_reset():
    a, b = PID(ROBOT), PID(ROBOT)
    first = _run(a)
    assert first == _run(b)
    hist = [replace(r) for r in a.history]
    a.reset()
    assert a.history == [] and a.solve_times == [] and a.integrals == (0.0, 0.0)
    assert _run(a) == first
    assert a.history == hist


# --- anti-windup -------------------------------------------------------------------------------
def _saturate_then_recover(anti_windup, hold=40, after=30):
    pid = PID(ROBOT, anti_windup=anti_windup)
    for k in range(hold):  # point 2 m ahead: both fins saturate
        pid.step(float(k), state(), point(2.0, 0.0))
    held_integral = pid.integrals[0]
    saturated_after = 0
    for k in range(hold, hold + after):  # point now 5 cm ahead
        pid.step(float(k), state(), point(0.05, 0.0))
        if pid.history[-1].gamma_AR == AMAX:  # at the upper bound (a lower-bound clip is the D kick)
            saturated_after += 1
    return pid, held_integral, saturated_after


def test_anti_windup_clamps_and_recovers():
    pid, held, sat_after = _saturate_then_recover("clamp")
    first = pid.history[:40]
    assert all(r.saturated_right and r.saturated_left for r in first)
    assert all(r.held_1 for r in first)
    assert held == 0.0  # the integrator never grew while saturated
    assert sat_after == 0  # off the upper bound at the first sample after the error drops
    _, held_none, sat_none = _saturate_then_recover("none")
    assert held_none == pytest.approx(40 * 2.0)  # grew by t_s * r_e every sample
    assert sat_none >= 10  # wound up: stays saturated long after the error dropped


def test_anti_windup_heading_channel():
    pid = PID(ROBOT)
    for k in range(30):  # point 45 deg to the left: the differential command saturates
        pid.step(float(k), state(), point(0.05, 0.05))
    recs = pid.history
    assert all(r.saturated_left for r in recs)
    assert all(r.held_2 for r in recs[1:])
    assert abs(pid.integrals[1]) <= 2 * math.pi / 4  # at most the first sample's t_s * phi_e
    none = PID(ROBOT, anti_windup="none")
    for k in range(30):
        none.step(float(k), state(), point(0.05, 0.05))
    assert none.integrals[1] == pytest.approx(30 * math.pi / 4)


# --- linear analysis ---------------------------------------------------------------------------
def test_transfer_function_matches_controller():
    """The discrete C(z) of the analysis is the law the controller runs (unsaturated)."""
    import control

    n = 25
    k = np.arange(n)
    r = 0.1 + 0.01 * np.sin(0.7 * k)
    phi = 0.03 * np.cos(0.4 * k)
    pid = PID(ROBOT)
    for k in range(n):
        X_r, Y_r = r[k] * math.cos(phi[k]), r[k] * math.sin(phi[k])
        pid.step(float(k), state(), point(X_r, Y_r))
    h = pid.history_array()
    assert not h["saturated_right"].any() and not h["saturated_left"].any()
    g = PIDGains.paper()
    for which, err, u in ((1, h["r_e"], h["u_p1"]), (2, h["phi_e"], h["u_p2"])):
        C = pid_transfer_function(*g.channel(which), 1.0)
        resp = np.squeeze(control.forced_response(C, T=np.arange(n, dtype=float), U=err).outputs)
        # zero initial conditions mean e_{-1} = 0 for C(z); the controller skips that first D kick
        assert resp[0] - u[0] == pytest.approx(g.channel(which)[2] * err[0], rel=1e-12)
        np.testing.assert_allclose(resp[1:], u[1:], rtol=1e-9, atol=1e-12)


def test_swimming_point_is_steady_and_plants_decouple():
    pt = swimming_point(ROBOT, math.radians(20))
    assert pt.speed > 0
    np.testing.assert_allclose(averaged_rhs(pt.state, pt.u, ROBOT)[3:], 0.0, atol=1e-12)
    A, B = linearize(ROBOT, pt)
    assert B[3, 0] > 0 and B[5, 1] > 0  # more amplitude: more thrust; right minus left: CCW
    P1, P2 = pid_plants(A, B)
    assert P1.nstates == 2 and P2.nstates == 3
    with pytest.raises(ValueError):
        swimming_point(ROBOT, math.radians(20), zeta=ROBOT.zeta_min)  # no forward thrust


def test_ultimate_gain_of_sampled_integrator():
    import control

    b, ts = 0.5, 1.0
    P = control.tf([b * ts], [1.0, -1.0], ts)  # ZOH integrator: pole 1 - K b ts
    ug = ultimate_gain(P)
    assert ug.k_u == pytest.approx(2.0 / (b * ts), rel=1e-8)
    assert ug.period_u == pytest.approx(2.0 * ts)
    assert ug.k_low == 0.0
    # a double integrator cannot be stabilised by proportional feedback
    P2 = control.c2d(control.tf([1.0], [1.0, 0.0, 0.0]), ts, "zoh")
    assert ultimate_gain(P2).k_u is None
    assert ziegler_nichols(10.0, 2.0) == pytest.approx((6.0, 6.0, 1.5))
    with pytest.raises(ValueError):
        ziegler_nichols(0.0, 1.0)


def test_ultimate_gain_agrees_with_margin_on_distance_plant():
    import control

    A, B = linearize(ROBOT, swimming_point(ROBOT, math.radians(20)))
    P1d = control.c2d(pid_plants(A, B)[0], 1.0, "zoh")
    gm, _, wcg, _ = control.margin(P1d)
    ug = ultimate_gain(P1d)
    assert ug.k_u == pytest.approx(gm, rel=1e-6)
    assert ug.period_u == pytest.approx(2 * math.pi / wcg, rel=1e-6)
    assert np.abs(closed_loop_poles(0.99 * ug.k_u * control.tf(P1d))).max() < 1.0


def test_closed_loop_averaged_tracks_backward_straight_line():
    ref = piecewise_reference([(0.0, -0.005, 0.0)], psi0=math.pi, start=(1.0, 0.6), duration=60.0)
    pid = PID(ROBOT)
    x0 = np.array([1.05, 0.62, math.pi + 0.1, 0.0, 0.0, 0.0])
    _, cmds, samples = closed_loop_averaged(pid, ROBOT, ref, x0, 60)
    assert len(cmds) == 60 and samples.shape == (61, 6)
    err = np.hypot(*(samples[:, :2] - ref.pose(np.arange(61.0))[:, :2]).T)
    # a P-dominated loop lags the moving point; K_I1 = 0.02 removes the lag only over minutes
    assert err[-20:].max() < 0.08
    assert err[-10:].mean() < err[20:30].mean()
    assert all(c.zeta == ROBOT.zeta_min for c in cmds[-20:])  # swims backward, tail first


def test_stabilising_yaw_damping_is_the_boundary():
    A, B = linearize(ROBOT, swimming_point(ROBOT, math.radians(20)))
    g = PIDGains.paper()
    d = stabilising_yaw_damping(A, B, g)
    assert d > 0  # straight swimming: the paper's heading loop is unstable in the linear model
    assert np.abs(closed_loop_poles(heading_loop(A, B, g, yaw_damping=1.01 * d))).max() < 1.0
    assert np.abs(closed_loop_poles(heading_loop(A, B, g, yaw_damping=0.99 * d))).max() > 1.0
    with pytest.raises(ValueError):
        heading_loop(A, B, g, yaw_damping=-1.0)


def test_yaw_damping_linearisation_and_describing_function():
    c4 = ROBOT.c4
    assert turn_rate_damping(ROBOT, -0.02) == pytest.approx(2 * c4 * 0.02)
    assert turn_rate_damping(ROBOT, 0.0) == 0
    # describing function of w|w| for w = W sin(t): the first harmonic of W^2 sin|sin| is 8 W^2 / (3 pi)
    t = np.linspace(0.0, 2 * math.pi, 20001)
    W = 0.3
    first = np.trapezoid(c4 * W * np.sin(t) * np.abs(W * np.sin(t)) * np.sin(t), t) / math.pi
    assert describing_function_damping(ROBOT, W) * W == pytest.approx(first, rel=1e-6)
    assert limit_cycle_amplitude(ROBOT, describing_function_damping(ROBOT, W)) == pytest.approx(W)
    for bad in (math.nan, -1.0):
        with pytest.raises(ValueError):
            limit_cycle_amplitude(ROBOT, bad)
        with pytest.raises(ValueError):
            describing_function_damping(ROBOT, bad)


def test_heading_plant_and_zn_comparison():
    import control

    pt = swimming_point(ROBOT, math.radians(20))
    A, B = linearize(ROBOT, pt)
    g = PIDGains.paper()
    loop = pid_transfer_function(*g.channel(2), 1.0) * heading_plant(A, B, 1.0, 0.1)
    np.testing.assert_allclose(closed_loop_poles(loop), closed_loop_poles(heading_loop(A, B, g, 1.0, 0.1)))
    zn = zn_comparison(A, B, g, 1.0, ROBOT, omega_turn=0.02)
    assert zn.distance == ultimate_gain(control.c2d(pid_plants(A, B)[0], 1.0, "zoh"))
    assert zn.heading_straight.k_u is None  # no P gain stabilises the undamped heading
    turning = ultimate_gain(heading_plant(A, B, 1.0, turn_rate_damping(ROBOT, 0.02)))
    assert zn.heading_turning == turning and turning.k_u is not None
    assert zn.zn == pytest.approx((*ziegler_nichols(zn.distance.k_u, zn.distance.period_u),
                                   *ziegler_nichols(turning.k_u, turning.period_u)))  # fmt: skip
    rows = zn.rows()
    assert [(r["gain"], r["unit"]) for r in rows] == list(GAIN_UNITS)
    assert rows[0]["paper"] == g.KP1 and rows[3]["paper"] == g.KP2
    assert rows[4]["ratio"] == pytest.approx(g.KI2 / zn.zn[4])
    with pytest.raises(ValueError, match="no ultimate gain"):
        zn_comparison(A, B, g, 1.0, ROBOT, omega_turn=0.0)


def test_limit_cycle_prediction_matches_the_averaged_model():
    pt = swimming_point(ROBOT, math.radians(20))
    A, B = linearize(ROBOT, pt)
    g = PIDGains.paper()
    cycle = limit_cycle(ROBOT, PID(ROBOT), pt, A, B, g, 1.0, steps=60)
    assert cycle.stabilising_damping == pytest.approx(stabilising_yaw_damping(A, B, g))
    assert cycle.predicted == pytest.approx(limit_cycle_amplitude(ROBOT, cycle.stabilising_damping))
    assert 0.7 < cycle.simulated / cycle.predicted < 1.5 and cycle.peak >= cycle.simulated / math.sqrt(2)
    assert cycle.trajectory.t[-1] == pytest.approx(60.0)
    with pytest.raises(ValueError, match="settle"):
        limit_cycle(ROBOT, PID(ROBOT), pt, A, B, g, 1.0, steps=5, settle=10.0)


def test_straight_line_run_errors_and_history():
    x0 = [1.05, 0.62, math.pi + 0.1, 0.0, 0.0, 0.0]
    run = straight_line_run(PID(ROBOT), ROBOT, -0.005, math.pi, x0, 20)
    assert run.samples.shape == (21, 6) and run.times[-1] == pytest.approx(20.0)
    assert run.position_error[0] == pytest.approx(math.hypot(0.05, 0.02))
    assert run.heading_error[0] == pytest.approx(0.1)
    assert len(run.history["zeta"]) == 20 and np.all(run.history["zeta"][-10:] == ROBOT.zeta_min)
