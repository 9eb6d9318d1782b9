"""Fin kinematics (eq. 9) and averaged forces (eq. 11-13)."""

import math

import numpy as np
import pytest
from scipy.integrate import quad

from fishlab.fins import (
    averaged_fin_forces,
    averaged_fin_forces_array,
    averaged_fin_forces_floats,
    fin_acceleration,
    fin_angle,
    fin_rate,
    side_sign,
)
from fishlab.params import FinBeat

BEATS = [
    FinBeat(math.radians(45), math.radians(30), 1.0, 2.0),
    FinBeat(math.radians(45), math.radians(40), 1.0, 1 / 3.5),
    FinBeat(math.radians(60), math.radians(10), 0.7, 3.5),
    FinBeat(math.radians(45), math.radians(20), 1.0, 1.0),
]


@pytest.mark.parametrize("beat", BEATS)
def test_angle_and_rate_continuous_at_both_switches(beat):
    eps = 1e-9
    for t_switch in (beat.power_time, beat.period, 2 * beat.period):
        assert fin_angle(t_switch - eps, beat) == pytest.approx(fin_angle(t_switch + eps, beat), abs=1e-7)
        assert fin_rate(t_switch - eps, beat) == pytest.approx(0.0, abs=1e-6)
        assert fin_rate(t_switch + eps, beat) == pytest.approx(0.0, abs=1e-6)
    # extremes of the stroke
    assert fin_angle(0.0, beat) == pytest.approx(beat.gamma0 - beat.gammaA)
    assert fin_angle(beat.power_time, beat) == pytest.approx(beat.gamma0 + beat.gammaA)


@pytest.mark.parametrize("beat", BEATS)
def test_rate_and_acceleration_are_derivatives(beat):
    t = np.linspace(0.013, 2.97, 301)
    t = t[np.abs(((t / beat.period) % 1.0) * beat.period - beat.power_time) > 1e-3]
    h = 1e-6
    rate_fd = (fin_angle(t + h, beat) - fin_angle(t - h, beat)) / (2 * h)
    acc_fd = (fin_rate(t + h, beat) - fin_rate(t - h, beat)) / (2 * h)
    np.testing.assert_allclose(fin_rate(t, beat), rate_fd, atol=1e-6)
    np.testing.assert_allclose(fin_acceleration(t, beat), acc_fd, atol=1e-4)


def test_power_stroke_increases_and_range():
    beat = BEATS[0]
    t = np.linspace(0, beat.period, 1001)
    g = fin_angle(t, beat)
    assert g.min() >= beat.gamma0 - beat.gammaA - 1e-12
    assert g.max() <= beat.gamma0 + beat.gammaA + 1e-12
    power = t < beat.power_time
    assert np.all(fin_rate(t[power][1:], beat) > 0)
    assert np.all(fin_rate(t[~power][1:-1], beat) < 0)


def test_kinematics_reject_nan_time():
    with pytest.raises(ValueError, match="finite"):
        fin_angle(float("nan"), BEATS[0])


def _beat_average(fun, beat):
    """Cycle average of fun(g, gdot) over one beat (adaptive quadrature, split at the switch)."""

    def integrand(t):
        return fun(fin_angle(t, beat), fin_rate(t, beat))

    total = quad(integrand, 0, beat.power_time, epsabs=1e-14, epsrel=1e-12)[0]
    total += quad(integrand, beat.power_time, beat.period, epsabs=1e-14, epsrel=1e-12)[0]
    return total / beat.period


@pytest.mark.parametrize("beat", BEATS)
def test_printed_averages_equal_truncated_reduced_model(robot, beat):
    """(11) and the lambda part of (12) are the averages of the reduced blade element with
    sin g ~ g - g^3/6 and cos g ~ 1 - g^2/2 (docs/design.md, decision 3)."""
    k = robot.water_density * robot.normal_force_coef * robot.fin_chord * robot.fin_span**3 / 6
    fx = _beat_average(lambda g, gd: k * gd * abs(gd) * (g - g**3 / 6), beat) / robot.m1
    fy_lam = _beat_average(lambda g, gd: k * gd * abs(gd) * (1 - g**2 / 2), beat) / robot.m2
    fx_pkg, fy_pkg, tau_pkg = averaged_fin_forces(beat, robot)
    fy_mp_only = averaged_fin_forces(beat, robot.with_values(normal_force_coef=1e-300))[1]
    assert fx_pkg == pytest.approx(fx, rel=1e-9, abs=1e-15)
    assert fy_pkg - fy_mp_only == pytest.approx(fy_lam, rel=1e-9, abs=1e-15)
    assert tau_pkg == pytest.approx(robot.fin_offset * robot.m1 / robot.J3 * fx_pkg, rel=1e-12, abs=1e-15)


@pytest.mark.parametrize("beat", BEATS)
def test_exact_averages_equal_untruncated_reduced_model(robot, beat):
    k = robot.water_density * robot.normal_force_coef * robot.fin_chord * robot.fin_span**3 / 6
    fx = _beat_average(lambda g, gd: k * gd * abs(gd) * math.sin(g), beat) / robot.m1
    fy = _beat_average(lambda g, gd: k * gd * abs(gd) * math.cos(g), beat) / robot.m2
    got = averaged_fin_forces(beat, robot, exact=True)
    assert got[0] == pytest.approx(fx, rel=1e-9, abs=1e-15)
    assert got[1] == pytest.approx(fy, rel=1e-9, abs=1e-15)
    assert got[2] == pytest.approx(robot.fin_offset * robot.m1 / robot.J3 * got[0], rel=1e-12, abs=1e-15)


@pytest.mark.parametrize("exact", [False, True])
def test_left_fin_mirrors_right(robot, exact):
    beat = BEATS[0]
    r = averaged_fin_forces(beat, robot, "right", exact)
    left = averaged_fin_forces(beat, robot, "left", exact)
    assert left == pytest.approx((r[0], -r[1], -r[2]))
    assert r[2] > 0  # right-fin thrust turns the robot left (counter-clockwise)


def test_thrust_sign_follows_zeta(robot):
    forward = averaged_fin_forces(robot.beat(math.radians(30), 3.0), robot)[0]
    backward = averaged_fin_forces(robot.beat(math.radians(30), 1 / 3.0), robot)[0]
    neutral = averaged_fin_forces(robot.beat(math.radians(30), 1.0), robot)
    assert forward > 0 > backward
    assert neutral[0] == neutral[2] == 0.0
    # the printed (12) keeps a truncation artefact from m_p at zeta = 1; the exact average has none
    assert neutral[1] > 0
    assert averaged_fin_forces(robot.beat(math.radians(30), 1.0), robot, exact=True) == (0.0, 0.0, 0.0)
    # (zeta^2 - 1)/zeta is odd under zeta -> 1/zeta
    assert backward == pytest.approx(-forward)


def test_array_form_matches_scalar(robot):
    rng = np.random.default_rng(0)
    gA = rng.uniform(0, robot.amplitude_max, 50)
    z = rng.uniform(robot.zeta_min, robot.zeta_max, 50)
    fx, fy, tau = averaged_fin_forces_array(robot.gamma0, gA, robot.period, z, robot)
    for i in range(50):
        assert (fx[i], fy[i], tau[i]) == pytest.approx(averaged_fin_forces(robot.beat(gA[i], z[i]), robot))


@pytest.mark.parametrize(
    ("args", "message"),
    [
        ((0.7, 0.3, 1.0, float("nan")), "finite"),
        ((0.7, 0.3, -1.0, 2.0), "period"),
        ((0.7, 0.3, 1.0, 0.0), "zeta"),
        ((0.7, float("inf"), 1.0, 2.0), "finite"),
    ],
)
def test_array_form_rejects_bad_input(robot, args, message):
    with pytest.raises(ValueError, match=message):
        averaged_fin_forces_array(*args, robot)


def test_bad_side(robot):
    with pytest.raises(ValueError, match="side"):
        averaged_fin_forces(BEATS[0], robot, "middle")
    with pytest.raises(ValueError, match="side"):
        side_sign("up")


def test_averaged_forces_of_floats_are_bitwise_the_array_form(robot):
    """averaged_fin_forces_floats is averaged_fin_forces_array on (2, 1) amplitudes and a (1, 1)
    zeta to the last bit (the allocation's official u of one beat pair uses it)."""
    rng = np.random.default_rng(3)
    for n in range(3000):
        rob = robot if n % 2 else robot.with_values(fin_effective_mass=0.01 * rng.uniform(0.1, 3.0))
        g0 = rng.uniform(0.3, 1.3)
        amps = rng.uniform(0.0, 0.7, 2) * (0.0 if n % 97 == 0 else 1.0)
        zeta = math.exp(rng.uniform(-1.5, 1.5)) if n % 13 else 1.0
        period = rng.uniform(0.5, 2.0)
        fx, fy, tau = averaged_fin_forces_array(g0, amps[:, None], period, np.array([[zeta]]), rob)
        got = averaged_fin_forces_floats(g0, tuple(amps), period, zeta, rob)
        assert got == [(fx[i, 0], fy[i, 0], tau[i, 0]) for i in range(2)]
    with pytest.raises(ValueError, match="finite"):
        averaged_fin_forces_floats(0.7, (float("nan"),), 1.0, 1.5, robot)
    with pytest.raises(ValueError, match="zeta"):
        averaged_fin_forces_floats(0.7, (0.3,), 1.0, 0.0, robot)
