"""Tests of fishlab.symbolic.fin_forces (SymPy derivation of eq. 11-13) and fishlab.viz.drawings."""

import math

import matplotlib
import numpy as np
import pytest
import sympy as sp

from fishlab.fins import averaged_fin_forces, averaged_fin_forces_array
from fishlab.params import FinBeat, RobotParams
from fishlab.symbolic import fin_forces as d

S = d.SYM


@pytest.fixture(scope="module")
def robot():
    return RobotParams.paper()


def test_blade_element_reduced_reaction():
    load = d.blade_element_load("right")
    k = sp.Rational(1, 6) * S.rho * S.lam * S.Dp * S.Sp**3 * S.gd * sp.Abs(S.gd)
    assert sp.simplify(load.fx - k * sp.sin(S.g)) == 0
    assert sp.simplify(load.fy - k * sp.cos(S.g)) == 0
    assert sp.simplify(load.tau_pivot - S.Cp * k * sp.sin(S.g)) == 0
    left = d.blade_element_load("left")
    assert sp.simplify(left.fy + load.fy) == 0 and sp.simplify(left.tau_pivot + load.tau_pivot) == 0


def test_stroke_kinematics_continuous_at_switches():
    p, r = d.stroke_kinematics("power"), d.stroke_kinematics("recovery")
    assert sp.simplify(p.gamma.subs(S.phi, sp.pi) - r.gamma.subs(S.phi, 0)) == 0
    assert sp.simplify(p.gdot.subs(S.phi, sp.pi)) == 0 and sp.simplify(r.gdot.subs(S.phi, sp.pi)) == 0
    assert sp.simplify(r.gamma.subs(S.phi, sp.pi) - p.gamma.subs(S.phi, 0)) == 0


@pytest.mark.parametrize("side", ["right", "left"])
def test_derived_equals_printed(side):
    sign = 1 if side == "right" else -1
    fx, fy, tau = d.derived_averages(side)
    assert sp.simplify(fx - d.printed_eq11()) == 0
    assert sp.simplify(fy - sign * d.printed_eq12()) == 0
    assert sp.simplify(tau - sign * d.printed_eq13()) == 0
    assert sp.simplify(d.printed_eq13() - S.Cp * S.m1 / S.J3 * d.printed_eq11()) == 0


def test_mp_term_origin_and_exact_zero():
    inert = d.inertial_reaction("right")
    # y component: +m_p S_p/2 (cos g gdd - sin g gd^2) = m_p S_p/2 d^2/dt^2 sin g
    expected = S.mp * S.Sp / 2 * (sp.cos(S.g) * S.gdd - sp.sin(S.g) * S.gd**2)
    assert sp.simplify(inert[1] - expected) == 0
    assert sp.simplify(d.cycle_average(inert[1], truncate=True) / S.m2 - d.printed_eq12_mp()) == 0
    assert d.cycle_average(inert[0], truncate=True) == 0
    for part in inert:
        for _, residual, boundary in d.total_derivative_check(part).values():
            assert residual == 0 and boundary == 0
    first = d.inertial_reaction_truncated_first("right")
    assert all(d.cycle_average(c, truncate=True) == 0 for c in first)


def test_exact_series_reproduces_truncated():
    lhs, rhs = d.bessel_identity_series(10)
    assert sp.expand(lhs - rhs) == 0
    hydro = d.derived_averages("right", with_inertia=False)
    for e, t in zip(d.exact_averages("right"), hydro, strict=True):
        # expand in a bookkeeping scale eps (g0 -> eps g0, gA -> eps gA) to total order 5
        eps = sp.Symbol("eps", positive=True)
        scale = {S.g0: eps * S.g0, S.gA: eps * S.gA}
        diff = sp.series(e.subs(scale, simultaneous=True) - t.subs(scale, simultaneous=True), eps, 0, 6)
        assert sp.simplify(diff.removeO()) == 0


def test_lambdified_matches_fins(robot):
    rng = np.random.default_rng(7)
    n = 50
    g0 = rng.uniform(0.05, math.pi / 2, n)
    gA = rng.uniform(0.01, robot.amplitude_max, n)
    z = rng.uniform(robot.zeta_min, robot.zeta_max, n)
    T = rng.uniform(0.5, 2.0, n)
    for exact in (False, True):
        ours = np.array(d.averages_numeric(g0, gA, T, z, robot, exact=exact))
        ref = np.array(averaged_fin_forces_array(g0, gA, T, z, robot, exact))
        np.testing.assert_allclose(ours, ref, rtol=1e-12, atol=1e-15)
        left = np.array(d.averages_numeric(g0[:5], gA[:5], T[:5], z[:5], robot, exact=exact, side="left"))
        for i in range(5):
            beat = FinBeat(g0[i], gA[i], T[i], z[i])
            np.testing.assert_allclose(
                left[:, i], averaged_fin_forces(beat, robot, "left", exact), rtol=1e-12
            )


def test_span_moment_extra_and_plant_at_rest(robot):
    extra, avg = d.span_moment_extra("right")
    assert sp.simplify(extra - S.Dp * S.Sp**4 * S.lam * S.rho * S.gd * sp.Abs(S.gd) / 8) == 0
    beat = robot.beat(math.radians(25), 2.5)
    out = d.plant_sweep(robot, beat, [[0.0, 0.0, 0.0]])
    plant, exact = out["plant"][0], out["exact"][0]
    np.testing.assert_allclose(plant[:2], exact[:2], rtol=1e-6)
    vals = {**d.robot_values(robot), S.gA: beat.gammaA, S.zeta: beat.zeta, S.Tp: beat.period}
    np.testing.assert_allclose(plant[2], exact[2] + float(avg.subs(vals)) / robot.J3, rtol=1e-6)


def test_truncation_error_limits(robot):
    err = d.truncation_error(np.array([0.0, math.radians(45)]), np.array([0.0, 0.0]), robot)
    assert abs(err["x"][0]) < 1e-12  # both forms agree at the origin
    g0 = math.radians(45)
    assert abs(err["x"][1] - (g0 * (24 - 4 * g0**2) / 24 / math.sin(g0) - 1)) < 1e-9
    with pytest.raises(ValueError):
        d.truncation_error(0.5, 0.3, robot, zeta=1.0)
    with pytest.raises(ValueError):
        d.averages_numeric(np.nan, 0.3, 1.0, 2.0, robot)
    with pytest.raises(ValueError):
        d.averages_numeric(0.5, 0.3, 1.0, -2.0, robot)


def test_drawings(robot):
    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    from fishlab.viz.drawings import body_outline, figure1

    outline = body_outline(robot)
    assert np.isclose(outline[:, 1].max(), robot.fin_offset, rtol=1e-3)
    assert np.isclose(np.ptp(outline[:, 0]), robot.body_length)
    fig, axes = figure1(robot, math.radians(60), math.radians(30), math.radians(50))
    assert len(axes) == 3  # panels (a), (b) and (c) of the paper's Fig. 1
    assert [ax.get_title()[:3] for ax in axes] == ["(a)", "(b)", "(c)"]
    plt.close(fig)
    with pytest.raises(ValueError):
        figure1(robot, -0.1, 0.5, 0.5)


def test_integrate_trig_polynomial_matches_sympy():
    c, s = sp.cos(S.phi), sp.sin(S.phi)
    for a, b in ((0, 0), (2, 0), (0, 2), (2, 2), (3, 2), (4, 1), (1, 3), (0, 5)):
        expected = sp.integrate(c**a * s**b, (S.phi, 0, sp.pi))
        assert sp.simplify(d.integrate_trig_polynomial(3 * S.g0 * c**a * s**b) - 3 * S.g0 * expected) == 0
    with pytest.raises(ValueError):
        d.integrate_trig_polynomial(sp.cos(S.gA * c))


@pytest.mark.parametrize("component", ["fx", "fy", "tau"])
def test_average_stages_lead_to_the_derived_and_printed_forms(component):
    st = d.average_stages(component)
    k = ("fx", "fy", "tau").index(component)
    load = d.blade_element_load("right")
    assert st.load == (load.fx, load.fy, load.tau_pivot)[k]
    assert not st.truncated.has(sp.sin(S.g)) and not st.truncated.has(sp.cos(S.g))  # sin, cos truncated
    assert set(st.integrands) == {"power", "recovery"} and all(v.has(S.phi) for v in st.integrands.values())
    assert sp.simplify(sum(st.stroke_averages.values()) - st.average) == 0
    assert sp.simplify(st.final - d.derived_averages("right")[k]) == 0
    printed = (d.printed_eq11(), d.printed_eq12(), d.printed_eq13())[k]
    assert sp.simplify(st.final - printed) == 0
    assert (st.inertial == 0) == (component != "fy")  # only (12) has the m_p term
    with pytest.raises(ValueError):
        d.average_stages("fz")
