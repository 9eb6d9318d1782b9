"""Plant (eq. 7, blade element) and averaged model (eq. 10): accuracy and physical sanity."""

import itertools
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from fishlab.fins import averaged_fin_forces
from fishlab.model import (
    BeatPair,
    UnitScaling,
    _span_integrals,
    angle_of_attack,
    averaged_rhs,
    body_terms,
    fin_inputs,
    fin_load,
    plant_cycle_average,
    plant_rhs,
    simulate_averaged,
    simulate_plant,
)
from fishlab.params import ParameterError

GRID = np.array([-0.2, -0.05, -1e-9, 0.0, 1e-9, 0.03, 0.2])


def test_body_terms_finite_everywhere_and_zero_at_rest(robot):
    vx, vy, wz = np.meshgrid(GRID, GRID, np.array([-2.0, 0.0, 1.5]), indexing="ij")
    f = np.array(body_terms(vx, vy, wz, robot))
    assert np.all(np.isfinite(f))
    assert body_terms(0.0, 0.0, 0.0, robot) == (0.0, 0.0, 0.0)


def test_body_terms_continuous_across_vx_zero_and_rest(robot):
    """Lipschitz-like: tiny velocity changes give tiny force changes, incl. v_x = 0 and rest."""
    rng = np.random.default_rng(1)
    for _ in range(2000):
        v = rng.normal(0, 0.1, 3) * rng.choice([1.0, 1e-3, 1e-8], 3)
        v[rng.integers(0, 3)] = 0.0
        dv = rng.normal(0, 1e-9, 3)
        f0 = np.array(body_terms(*v, robot))
        f1 = np.array(body_terms(*(v + dv), robot))
        assert np.max(np.abs(f1 - f0)) < 1e-5


def test_angle_of_attack_small_angle_and_backward(robot):
    assert angle_of_attack(0.1, 0.001) == pytest.approx(math.atan(0.01), rel=1e-4)
    # backward swimming: same sign as the paper's arctan(vy/vx)
    assert np.sign(angle_of_attack(-0.1, 0.01)) == np.sign(math.atan(0.01 / -0.1))
    assert angle_of_attack(0.0, 0.3) == 0.0
    assert angle_of_attack(0.0, 0.0) == 0.0


def test_body_drag_opposes_motion(robot):
    for v in (0.05, -0.05):
        assert v * body_terms(v, 0.0, 0.0, robot)[0] < 0
        assert v * body_terms(0.0, v, 0.0, robot)[1] < 0
        assert v * body_terms(0.0, 0.0, v, robot)[2] < 0


def test_body_terms_reject_nan(robot):
    with pytest.raises(ValueError, match="finite"):
        body_terms(float("nan"), 0.0, 0.0, robot)


def _reference_span_integrals(a, b, span, n=400_000):
    """Composite Simpson on a fine grid with the sign change of w as a node."""
    nodes = [0.0, span]
    if b != 0 and 0 < -a / b < span:
        nodes.insert(1, -a / b)
    i0 = i1 = 0.0
    for lo, hi in itertools.pairwise(nodes):
        r = np.linspace(lo, hi, n + 1)
        w = a + b * r
        wts = np.ones(n + 1)
        wts[1:-1:2], wts[2:-1:2] = 4, 2
        h = (hi - lo) / n / 3
        i0 += h * np.sum(wts * w * np.abs(w))
        i1 += h * np.sum(wts * r * w * np.abs(w))
    return i0, i1


def test_span_integration_exact_against_fine_reference(robot):
    rng = np.random.default_rng(2)
    span = robot.fin_span
    cases = [(0.0, -5.0), (0.1, 0.0), (-0.1, 0.0), (0.05, -2.0), (-0.02, 3.0), (1e-6, -1.0), (0.0, 0.0)]
    cases += [tuple(rng.normal(0, [0.1, 5.0])) for _ in range(40)]
    for a, b in cases:
        got = _span_integrals(a, b, span)
        ref = _reference_span_integrals(a, b, span)
        scale = max(abs(a) + abs(b) * span, 1e-12) ** 2 * span
        for g, r, s in zip(got, ref, (scale, scale * span), strict=True):
            assert abs(g - r) <= 1e-6 * max(abs(r), 1e-3 * s), (a, b, g, r)


def test_fin_load_at_rest_is_reduced_blade_element(robot):
    """Body at rest: hydrodynamic force (1/6) rho lam D S^3 gdot|gdot| (sin g, cos g) (decision 3)."""
    g, gd = 0.9, 2.5
    k = robot.water_density * robot.normal_force_coef * robot.fin_chord * robot.fin_span**3 / 6
    no_inertia = robot.with_values(fin_effective_mass=1e-300)
    fx, fy, mz = fin_load((0.0, 0.0, 0.0), g, gd, 0.0, no_inertia, "right")
    assert (fx, fy) == pytest.approx((k * gd * gd * math.sin(g), k * gd * gd * math.cos(g)), rel=1e-12)
    span_term = robot.water_density * robot.normal_force_coef * robot.fin_chord * robot.fin_span**4 / 8
    assert mz == pytest.approx(robot.fin_offset * fx + span_term * gd * gd, rel=1e-12)
    left = fin_load((0.0, 0.0, 0.0), g, gd, 0.0, no_inertia, "left")
    assert left == pytest.approx((fx, -fy, -mz), rel=1e-12)


def test_plant_cycle_average_at_rest_equals_exact_reduced_average(robot):
    pair = BeatPair(robot.beat(math.radians(35), 3.0), robot.beat(math.radians(15), 0.5))
    avg = plant_cycle_average(robot, pair, (0.0, 0.0, 0.0))
    for row, (beat, side) in enumerate(((pair.right, "right"), (pair.left, "left"))):
        exact = averaged_fin_forces(beat, robot, side, exact=True)
        assert avg[row, :2] == pytest.approx(exact[:2], rel=1e-9)


def test_inertial_reaction_averages_to_zero(robot):
    no_water = robot.with_values(normal_force_coef=1e-300)
    pair = BeatPair(robot.beat(math.radians(35), 3.0), robot.beat(math.radians(35), 3.0))
    assert np.max(np.abs(plant_cycle_average(no_water, pair, (0.0, 0.0, 0.0)))) < 1e-12


def test_at_rest_with_fins_still_stays_at_rest(robot):
    traj = simulate_plant(robot, [BeatPair.still(robot)] * 5, np.zeros(6))
    assert np.all(traj.x == 0.0)
    assert traj.t[-1] == pytest.approx(5.0)


def test_single_fin_pair(robot):
    right = BeatPair.single(robot, math.radians(30), 3.0)
    assert right.left.still and right.left.gamma0 == robot.gamma0
    assert right.right.gammaA == pytest.approx(math.radians(30)) and right.right.zeta == 3.0
    left = BeatPair.single(robot, math.radians(30), 3.0, side="left")
    assert left.right.still and left.left == right.right
    with pytest.raises(ParameterError, match="amplitude_max"):
        BeatPair.single(robot, math.radians(42), 3.0)
    assert BeatPair.single(robot, math.radians(42), 3.0, check=False).right.gammaA == math.radians(42)
    with pytest.raises(ValueError, match="side"):
        BeatPair.single(robot, 0.3, 3.0, side="both")


def test_coasting_decelerates_monotonically(robot):
    traj = simulate_plant(robot, [BeatPair.still(robot)] * 20, [0.0, 0.0, 0.0, 0.08, 0.01, 0.3])
    speed = np.hypot(traj.x[:, 3], traj.x[:, 4])
    assert np.all(np.diff(speed) < 0)
    # the coupling and lift terms of (8) do no work, drag and the still fins dissipate: the
    # kinetic energy falls monotonically (the yaw rate alone may change sign: Munk moment)
    vx, vy, wz = traj.x[:, 3:].T
    energy = 0.5 * (robot.m1 * vx**2 + robot.m2 * vy**2 + robot.J3 * wz**2)
    assert np.all(np.diff(energy) < 0)
    assert speed[-1] < 0.2 * speed[0]


def test_mirror_symmetry(robot):
    a, b = robot.beat(math.radians(35), 3.0), robot.beat(math.radians(10), 2.0)
    x0 = np.array([0.1, 0.2, 0.3, 0.01, 0.002, 0.05])
    mirror = np.array([1, -1, -1, 1, -1, -1])
    t1 = simulate_plant(robot, [BeatPair(a, b)] * 10, x0)
    t2 = simulate_plant(robot, [BeatPair(b, a)] * 10, x0 * mirror)
    np.testing.assert_allclose(t2.x, t1.x * mirror, atol=1e-12)


@pytest.mark.parametrize(("zeta", "sign"), [(3.0, 1), (1 / 3.0, -1)])
def test_thrust_direction_follows_zeta(robot, zeta, sign):
    beat = robot.beat(math.radians(30), zeta)
    traj = simulate_plant(robot, [BeatPair(beat, beat)] * 30, np.zeros(6))
    assert sign * traj.final[0] > 0.05  # tens of centimetres in 30 s
    assert abs(traj.final[1]) < 1e-12 and abs(traj.final[2]) < 1e-12
    assert sign * np.mean(traj.x[traj.t > 10, 3]) > 0


def test_rk4_kernel_matches_adaptive_reference(robot):
    pair = BeatPair(robot.beat(math.radians(38), 3.2), robot.beat(math.radians(12), 3.2))
    x0 = np.array([0.0, 0.0, 0.5, 0.02, -0.005, 0.1])
    traj = simulate_plant(robot, [pair] * 3, x0)
    t_cuts = [0.0]
    for k in range(3):
        t_cuts += [k + pair.right.power_time, k + 1.0]
    x = x0.copy()
    for lo, hi in itertools.pairwise(t_cuts):  # integrate each stroke separately
        sol = solve_ivp(lambda t, s, hi=hi: plant_rhs(t - 1e-12 * (t >= hi), s, pair, robot),
                        (lo, hi), x, rtol=1e-11, atol=1e-13, method="DOP853")  # fmt: skip
        x = sol.y[:, -1]
    np.testing.assert_allclose(traj.final, x, rtol=1e-6, atol=1e-8)


def test_plant_rejects_bad_input(robot):
    with pytest.raises(ValueError, match="finite"):
        simulate_plant(robot, [BeatPair.still(robot)], [0, 0, 0, float("nan"), 0, 0])
    with pytest.raises(TypeError, match="BeatPair"):
        simulate_plant(robot, [robot.beat(0.1, 2.0)], np.zeros(6))
    with pytest.raises(ValueError, match="period"):
        BeatPair(robot.beat(0.1, 2.0), type(robot.beat(0.1, 2.0))(robot.gamma0, 0.1, 2.0, 2.0))


def test_fin_inputs_sum_both_fins(robot):
    right, left = robot.beat(math.radians(30), 2.5), robot.beat(math.radians(10), 2.5)
    u = fin_inputs(BeatPair(right, left), robot)
    expected = np.add(averaged_fin_forces(right, robot, "right"), averaged_fin_forces(left, robot, "left"))
    np.testing.assert_allclose(u, expected)
    np.testing.assert_allclose(fin_inputs(BeatPair(right, left), robot, UnitScaling()), u)
    sym = fin_inputs(BeatPair(right, right), robot)
    assert sym[1] == pytest.approx(0.0, abs=1e-15) and sym[2] == pytest.approx(0.0, abs=1e-15)


def test_averaged_simulation_matches_adaptive_reference(robot):
    pair = BeatPair(robot.beat(math.radians(30), 2.5), robot.beat(math.radians(10), 2.5))
    x0 = np.array([0.0, 0.0, 1.0, 0.01, 0.0, 0.0])
    traj = simulate_averaged(robot, [pair] * 20, x0)
    u = fin_inputs(pair, robot)
    sol = solve_ivp(lambda t, s: averaged_rhs(s, u, robot), (0, 20), x0, rtol=1e-11, atol=1e-13)
    np.testing.assert_allclose(traj.final, sol.y[:, -1], rtol=1e-7, atol=1e-9)


def test_bad_input_raises_value_error(robot):
    pair = BeatPair.still(robot)
    nan = float("nan")
    with pytest.raises(ValueError, match="finite"):
        plant_cycle_average(robot, pair, (nan, 0.0, 0.0))
    with pytest.raises(ValueError, match="finite"):
        averaged_rhs(np.zeros(6), (0.0, nan, 0.0), robot)
    with pytest.raises(ValueError, match="finite"):
        plant_rhs(0.0, [0, 0, 0, 0, 0, nan], pair, robot)
    with pytest.raises(ValueError, match="dt"):
        simulate_averaged(robot, [pair], np.zeros(6), dt=0.0)
    with pytest.raises(ValueError, match="finite"):
        fin_load((0.0, 0.0, 0.0), nan, 0.0, 0.0, robot)
