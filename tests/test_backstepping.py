"""Backstepping outer loop (eq. 14-38): gains, derived Gamma, Lyapunov rate (35), aux system, step."""

import math
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fishlab.angles import wrap_angle
from fishlab.control import Backstepping, BacksteppingGains
from fishlab.control.backstepping import (
    auxiliary_rhs,
    box_saturation,
    propagate_auxiliary,
    simulate_closed_loop,
    tracking_error,
)
from fishlab.control.common import FinCommand
from fishlab.model import body_terms
from fishlab.params import ParameterError, data_path
from fishlab.reference import piecewise_reference

GAINS_TOML = data_path("backstepping.toml")
PAPER = dict(
    K_Xe=0.5, K_Ye=0.5, K_psie=0.6, K1=0.55, K2=0.58, K3=0.6,
    zeta1=0.05, zeta2=0.05, zeta3=0.1, zeta4=0.2, zeta5=0.4, zeta6=0.4,
)  # fmt: skip


@pytest.fixture(scope="module")
def controller(robot):
    return Backstepping(robot)


def _random_point(rng, scale=1.0):
    error = rng.normal(size=3) * scale * np.array([0.5, 0.5, 1.0])
    error[2] = np.clip(error[2], -3.0, 3.0)
    velocity = rng.normal(size=3) * np.array([0.05, 0.03, 0.3])
    aux = rng.normal(size=6) * 0.2 * scale
    reference = np.array(
        [abs(rng.normal()) * 0.01, rng.normal() * 1e-3, rng.uniform(-math.pi, math.pi),
         rng.normal() * 0.01, rng.normal() * 0.02, rng.normal() * 1e-3]
    )  # fmt: skip
    return error, velocity, aux, reference


# --- gains ------------------------------------------------------------------------------------
def test_paper_gains_and_conditions():
    g = BacksteppingGains.paper()
    assert g == BacksteppingGains(**PAPER)
    assert g.satisfies_conditions()
    conds = {c.name: c for c in g.gain_conditions()}
    assert conds["K1 > 1/(4 K_Xe)"].bound == pytest.approx(0.5)
    assert conds["K3 > 1/(4 K_psie)"].bound == pytest.approx(1 / 2.4)
    assert conds["K2 > 1/(4 K_Ye)"].margin == pytest.approx(0.08)
    weak = BacksteppingGains(**{**PAPER, "K1": 0.4})
    assert not weak.satisfies_conditions()
    assert [c.name for c in weak.gain_conditions() if not c.satisfied] == ["K1 > 1/(4 K_Xe)"]


def test_gains_frozen_and_positive():
    g = BacksteppingGains.paper()
    with pytest.raises(AttributeError):
        g.K1 = 1.0
    with pytest.raises(ParameterError, match="zeta3"):
        BacksteppingGains(**{**PAPER, "zeta3": 0.0})
    with pytest.raises(ParameterError, match="K_Xe"):
        BacksteppingGains(**{**PAPER, "K_Xe": float("nan")})


@pytest.mark.parametrize(
    ("old", "new", "match"),
    [
        ("K1 = 0.55", "K1 = -0.55", r"\[outer\] K1.*> 0"),
        ("zeta_4 = 0.2", "zeta_4 = 0", r"\[auxiliary\] zeta_4"),
        ("K2 = 0.58", "", "missing key 'K2'"),
        ("K3 = 0.6", "K3 = 0.6\nK4 = 1.0", "unknown key 'K4'"),
        ("K_Ye = 0.5", 'K_Ye = "0.5"', "expected a number"),
    ],
)
def test_bad_gain_file(tmp_path, old, new, match):
    text = GAINS_TOML.read_text()
    assert old in text
    path = tmp_path / "gains.toml"
    path.write_text(text.replace(old, new, 1))
    with pytest.raises(ParameterError, match=match) as info:
        BacksteppingGains.from_toml(path)
    assert str(path) in str(info.value)


def test_from_toml_roundtrip():
    assert BacksteppingGains.from_toml(GAINS_TOML) == BacksteppingGains.paper()


# --- error model (14)-(15) ----------------------------------------------------------------
def test_tracking_error_example(controller):
    e = tracking_error([1.0, 0.0, math.pi / 2], 0.0, 0.0, 0.0)
    np.testing.assert_allclose(e, [0.0, -1.0, math.pi / 2], atol=1e-15)
    ref = piecewise_reference([(0.0, -0.005, 0.0)], psi0=math.pi, duration=10.0).sample(0.0)
    e = controller.error([0.1, 0.2, -math.pi + 0.1, 0, 0, 0], ref)
    # heading difference -2 pi + 0.1 wraps to 0.1; body-frame position error rotated by psi
    assert e[2] == pytest.approx(0.1)
    assert math.hypot(e[0], e[1]) == pytest.approx(math.hypot(0.1, 0.2))


# --- nominal inputs (36) with the derived Gamma ----------------------------------------------
def test_nominal_inputs_match_sympy_derivation(controller, robot):
    from fishlab.symbolic.backstepping import nominal_inputs_function

    fun = nominal_inputs_function()
    g = controller.gains
    gains = (g.K_Xe, g.K_Ye, g.K_psie, g.K1, g.K2, g.K3, *g.zetas)
    rng = np.random.default_rng(4)
    for i in range(200):
        point = _random_point(rng, scale=1.0 if i < 150 else 20.0)
        f = [float(a) for a in body_terms(*point[1], robot)]
        expected = fun(*point, f, gains)
        got = controller.nominal_inputs(*point)
        np.testing.assert_allclose(got, expected, rtol=1e-10, atol=1e-12)


def test_nominal_inputs_discrepancy_detects_a_wrong_implementation(controller, robot):
    from fishlab.symbolic.backstepping import nominal_inputs_discrepancy

    g = controller.gains
    rng = np.random.default_rng(1)
    assert nominal_inputs_discrepancy(controller.nominal_inputs, robot, g, rng, 60, 40) < 1e-10

    def off_by_a_bit(*args):
        return controller.nominal_inputs(*args) * (1.0 + 1e-6)

    assert nominal_inputs_discrepancy(off_by_a_bit, robot, g, np.random.default_rng(1), 60, 40) > 1e-8


def _rates(controller, robot, error, velocity, aux, reference, u):
    """Independent state rates: (18), (22), (23) and the reference derivatives."""
    Xe, Ye, pe = error
    vx, vy, wz = velocity
    Vr, dVr, pbr, dpbr, wr, dwr = reference
    v = controller.nominal_inputs(error, velocity, aux, reference)
    f = np.array([float(a) for a in body_terms(vx, vy, wz, robot)])
    de = [vx - Vr * math.cos(pe - pbr) + wz * Ye, vy + Vr * math.sin(pe - pbr) - wz * Xe, wz - wr]
    z = controller.gains.zetas
    l1, l2, l3, l4, l5, l6 = aux
    du = np.asarray(u) - v
    dl = [-z[0] * l1 + l2, -z[1] * l2 + du[0] + Ye * du[2], -z[2] * l3 + l4,
          -z[3] * l4 + du[1] - Xe * du[2], -z[4] * l5 + l6, -z[5] * l6 + du[2]]  # fmt: skip
    dref = [dVr, 0.0, dpbr, 0.0, dwr, 0.0]  # dV_r, dpsibar_r, domega_r held (2nd derivatives 0)
    return np.array(de), f + np.asarray(u), np.array(dl), np.array(dref)


@pytest.mark.parametrize("u_kind", ["u=v", "random u", "u=0"])
def test_lyapunov_rate_equals_eq35(controller, robot, u_kind):
    """dV2/dt along the closed loop, by central differences, equals (35) whatever u is."""
    rng = np.random.default_rng({"u=v": 1, "random u": 2, "u=0": 3}[u_kind])
    h = 1e-6
    for _ in range(60):
        point = _random_point(rng)
        v = controller.nominal_inputs(*point)
        noise = rng.normal(size=3) * np.array([0.05, 0.05, 2.0])
        u = {"u=v": v, "random u": v + noise, "u=0": np.zeros(3)}[u_kind]
        rates = _rates(controller, robot, *point, u)
        plus = [p + h * r for p, r in zip(point, rates, strict=True)]
        minus = [p - h * r for p, r in zip(point, rates, strict=True)]
        fd = (controller.lyapunov(*plus) - controller.lyapunov(*minus)) / (2 * h)
        target = controller.lyapunov_rate_target(*point)
        assert fd == pytest.approx(target, rel=1e-6, abs=1e-8)


def test_printed_gamma_does_not_give_eq35(controller, robot):
    """Sanity check of the test above: dropping the erratum's terms breaks dV2/dt = (35)."""
    rng = np.random.default_rng(9)
    point = _random_point(rng)
    Z = controller.modified_errors(*point)[1]
    assert np.all(np.abs(Z[:2]) > 1e-3)
    g = controller.gains
    k = controller._terms(*point)
    missing1 = -g.zeta1 * k["dl1"] - g.zeta2 * k["l2"] - g.K_Xe * (k["dXe"] - k["dl1"]) - g.K1 * k["Z1"]
    v = controller.nominal_inputs(*point)
    v_printed = v - np.array([missing1, 0.0, 0.0])
    rates = _rates(controller, robot, *point, v_printed)
    h = 1e-6
    plus = [p + h * r for p, r in zip(point, rates, strict=True)]
    minus = [p - h * r for p, r in zip(point, rates, strict=True)]
    # with u = v_printed and the aux system fed by (u - v) = 0 when v is the printed one:
    rates_printed = list(rates)
    rates_printed[2] = _rates(controller, robot, *point, v)[2]  # aux forcing u - v = 0
    plus = [p + h * r for p, r in zip(point, rates_printed, strict=True)]
    minus = [p - h * r for p, r in zip(point, rates_printed, strict=True)]
    fd = (controller.lyapunov(*plus) - controller.lyapunov(*minus)) / (2 * h)
    target = controller.lyapunov_rate_target(*point)
    assert fd - target == pytest.approx(-Z[0] * missing1, rel=1e-5)
    assert abs(fd - target) > 1e-4


finite = st.floats(allow_nan=False, allow_infinity=False)


@settings(max_examples=150, deadline=None)
@given(
    st.lists(st.floats(-1e6, 1e6), min_size=3, max_size=3),
    st.lists(st.floats(-1e3, 1e3), min_size=3, max_size=3),
    st.lists(st.floats(-1e6, 1e6), min_size=6, max_size=6),
    st.lists(st.floats(-1e3, 1e3), min_size=6, max_size=6),
)
def test_no_nan_for_large_finite_states(controller, error, velocity, aux, reference):
    error[2] = wrap_angle(error[2])
    v = controller.nominal_inputs(error, velocity, aux, reference)
    assert v.shape == (3,) and np.all(np.isfinite(v))


@settings(max_examples=150, deadline=None)
@given(
    st.lists(finite, min_size=3, max_size=3),
    st.lists(finite, min_size=3, max_size=3),
    st.lists(finite, min_size=6, max_size=6),
    st.lists(finite, min_size=6, max_size=6),
)
def test_any_finite_state_gives_finite_or_valueerror(controller, error, velocity, aux, reference):
    try:
        v = controller.nominal_inputs(error, velocity, aux, reference)
    except ValueError:
        return
    assert np.all(np.isfinite(v))


def test_bad_inputs_raise(controller):
    point = _random_point(np.random.default_rng(0))
    with pytest.raises(ValueError, match="error"):
        controller.nominal_inputs([0.0, float("nan"), 0.0], *point[1:])
    with pytest.raises(ValueError, match="aux"):
        controller.nominal_inputs(point[0], point[1], [0.0] * 5, point[3])
    with pytest.raises(ValueError):
        Backstepping(controller.robot, sample_time=0.0)


# --- auxiliary system (23) --------------------------------------------------------------------
def test_aux_exact_solution_matches_fine_rk4():
    z = BacksteppingGains.paper().zetas  # zeta1 = zeta2 and zeta5 = zeta6: the repeated-root case
    rng = np.random.default_rng(5)
    for _ in range(5):
        lam0, du = rng.normal(size=6), rng.normal(size=3)
        Xe, Ye = rng.normal(size=2)
        exact = propagate_auxiliary(lam0, du, Xe, Ye, z, 1.0)
        n, lam = 2000, lam0.copy()
        h = 1.0 / n
        def f(x, du=du, Xe=Xe, Ye=Ye):
            return auxiliary_rhs(x, du, Xe, Ye, z)

        for _ in range(n):
            k1 = f(lam)
            k2 = f(lam + h / 2 * k1)
            k3 = f(lam + h / 2 * k2)
            k4 = f(lam + h * k3)
            lam = lam + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        np.testing.assert_allclose(exact, lam, rtol=1e-11, atol=1e-12)
    np.testing.assert_array_equal(propagate_auxiliary(np.ones(6), np.zeros(3), 0, 0, z, 0.0), np.ones(6))


# --- step -------------------------------------------------------------------------------------
class StubAllocator:
    """Deterministic stand-in for the inner loop: clips v to a box; fixed fin parameters."""

    def __init__(self, u_max):
        self.clip = box_saturation(u_max)
        self.calls = []

    def __call__(self, v, robot, scaling=None, solver="fast"):
        self.calls.append((np.array(v), scaling, solver))
        u = self.clip(v)
        return SimpleNamespace(gamma_AR=0.3, gamma_AL=0.2, zeta_f=2.0, cost=1.5, u=u, solve_time=1e-4)


def test_step_with_stub_allocator(robot):
    stub = StubAllocator([1e-3, 1e-3, 0.02])
    ctrl = Backstepping(robot, scaling="S", solver="ga", sample_time=1.0, allocator=stub)
    segments = [(0.0, -0.005, 0.0), (30.0, -0.005, 0.01)]
    ref = piecewise_reference(segments, psi0=math.pi, start=(1.5, 0.6)).sample
    state = np.array([1.7, 0.5, 2.8, 0.0, 0.0, 0.0])
    cmd = ctrl.step(0.0, state, ref(0.0))
    assert isinstance(cmd, FinCommand)
    assert (cmd.gamma_AR, cmd.gamma_AL, cmd.zeta) == (0.3, 0.2, 2.0)
    assert cmd.solve_time == ctrl.solve_times[0] > 0
    v_called, scaling, solver = stub.calls[0]
    assert scaling == "S" and solver == "ga"
    rec = ctrl.history[0]
    err = ctrl.error(state, ref(0.0))
    np.testing.assert_array_equal(rec.error, err)
    ref_tuple = ref(0.0).controller_tuple()
    np.testing.assert_allclose(rec.v, ctrl.nominal_inputs(err, state[3:], np.zeros(6), ref_tuple))
    np.testing.assert_array_equal(rec.v, v_called)
    assert np.any(rec.u != rec.v)  # the box is active
    expected = propagate_auxiliary(np.zeros(6), rec.u - rec.v, err[0], err[1], ctrl.gains.zetas, 1.0)
    np.testing.assert_allclose(ctrl.aux, expected)
    np.testing.assert_array_equal(rec.aux_next, ctrl.aux)
    assert rec.V2 == pytest.approx(ctrl.lyapunov(err, state[3:], np.zeros(6), ref(0.0).controller_tuple()))
    # second step starts from the updated aux
    ctrl.step(1.0, state, ref(1.0))
    np.testing.assert_array_equal(ctrl.history[1].aux, expected)
    arrays = ctrl.history_arrays()
    assert arrays["v"].shape == (2, 3) and arrays["t"].tolist() == [0.0, 1.0]
    ctrl.reset()
    assert ctrl.history == [] and ctrl.solve_times == [] and np.all(ctrl.aux == 0)


def test_step_rejects_bad_input(robot):
    ctrl = Backstepping(robot, allocator=StubAllocator([1, 1, 1]))
    ref = piecewise_reference([(0.0, 0.01, 0.0)], psi0=0.0, duration=10.0).sample(0.0)
    with pytest.raises(ValueError):
        ctrl.step(0.0, [0.0] * 5, ref)
    with pytest.raises(ValueError):
        ctrl.step(0.0, [0.0, 0.0, float("nan"), 0, 0, 0], ref)
    with pytest.raises(ValueError):
        ctrl.step(0.0, [0.0] * 6, (0.0,) * 6)


def test_step_with_real_allocator(robot):
    ctrl = Backstepping(robot)
    ref = piecewise_reference([(0.0, 0.005, 0.0)], psi0=0.0, duration=10.0).sample
    cmd = ctrl.step(0.0, [0.1, 0.05, 0.2, 0.0, 0.0, 0.0], ref(0.0))
    assert isinstance(cmd, FinCommand)
    assert 0 <= cmd.gamma_AR <= robot.amplitude_max + 1e-12
    assert 0 <= cmd.gamma_AL <= robot.amplitude_max + 1e-12
    assert robot.zeta_min - 1e-12 <= cmd.zeta <= robot.zeta_max + 1e-12
    rec = ctrl.history[0]
    assert np.all(np.isfinite(rec.u)) and np.all(np.isfinite(ctrl.aux))


# --- reference stand-in and closed loop --------------------------------------------------------
def test_closed_loop_converges_and_v2_decreases(robot):
    ctrl = Backstepping(robot)
    ref = piecewise_reference([(0.0, 0.005, 0.01)], psi0=0.0, start=(0.5, 0.5), duration=40.0).sample
    res = simulate_closed_loop(ctrl, ref, [0.8, 0.2, 1.0, 0.0, 0.0, 0.0], duration=30.0, dt=0.05)
    assert np.all(np.diff(res.V2) <= 1e-12)
    assert np.max(np.abs(res.aux)) == 0.0  # u = v: the auxiliary system stays at rest
    assert np.linalg.norm(res.error[-1]) < 0.02 * np.linalg.norm(res.error[0])


def test_saturated_closed_loop_v2_still_decreases(robot):
    ctrl = Backstepping(robot)
    ref = piecewise_reference([(0.0, 0.005, 0.01)], psi0=0.0, start=(0.5, 0.5), duration=40.0).sample
    clip = box_saturation([5e-3, 5e-3, 0.05])
    x0 = [0.8, 0.2, 1.0, 0.0, 0.0, 0.0]
    res = simulate_closed_loop(ctrl, ref, x0, duration=20.0, dt=0.05, realise=clip)
    assert np.max(np.abs(res.v - res.u)) > 1e-2  # saturation active
    assert np.max(np.abs(res.aux)) > 1e-2
    # dV2/dt = (35) <= 0 holds whatever u is (continuous time); RK4 error only
    assert np.all(np.diff(res.V2) <= 1e-9 * res.V2[0])


def test_helpers_unrealised_intervals_v2_increase():
    from fishlab.control.backstepping import ClosedLoopResult, mask_intervals, unrealised, v2_increase

    v = np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.0, 0.02, 0.0], [0.0, 0.0, 0.0]])
    u = np.zeros_like(v)
    np.testing.assert_array_equal(unrealised(v, u, [1.0, 1.0, 1.0]), [False, True, True, False])
    np.testing.assert_array_equal(unrealised(v, u, [1.0, 3.0, 1.0]), [False, True, False, False])
    with pytest.raises(ValueError):
        unrealised(v, u[:2], [1, 1, 1])
    t = np.arange(6.0)
    assert mask_intervals(t, [True, True, False, True, False, True]) == [(0, 1), (3, 3), (5, 5)]
    assert mask_intervals(t, [False] * 6) == []
    z = np.zeros((4, 3))
    res = ClosedLoopResult(t=np.arange(4.0), x=np.zeros((4, 6)), aux=np.zeros((4, 6)), error=z, modified=z,
                           Z=z, v=z, u=z, V2=np.array([3.0, 2.0, 2.5, 1.0]))  # fmt: skip
    assert v2_increase(res) == pytest.approx(0.5)
    assert v2_increase(res, switch_times=[2.0]) == pytest.approx(-1.0)


def test_compact_missing_terms():
    import sympy as sp

    from fishlab.symbolic.backstepping import compact_missing_terms, derive

    d = derive()
    s = d.sym
    c1, c2 = compact_missing_terms(d)
    free = {str(a) for a in c1.free_symbols}
    expected = {"K1", "K_Xe", r"\bar{Z}_1", r"\dot{\bar{X}}_e", "lambda_1", "lambda_2", "zeta_1", "zeta_2"}
    assert free == expected
    z1, z2, l1, l2 = s["zeta_1"], s["zeta_2"], s["lambda_1"], s["lambda_2"]
    Zb, dXb = sp.symbols(r"\bar{Z}_1 \dot{\bar{X}}_e")
    assert sp.expand(c1 - (-z1 * (-z1 * l1 + l2) - z2 * l2 - s["K_Xe"] * dXb - s["K1"] * Zb)) == 0
    assert {str(a) for a in c2.free_symbols} >= {"K2", "K_Ye", "zeta_3", "zeta_4"}


def test_sampled_simulation_matches_step_loop(robot):
    """simulate_closed_loop(continuous=False) reproduces a loop of Backstepping.step calls with the
    averaged model integrated over each sample (same inputs, same auxiliary states)."""
    from fishlab.model import averaged_rhs

    ref = piecewise_reference([(0.0, 0.005, 0.01)], psi0=0.0, start=(0.5, 0.5), duration=40.0).sample
    u_max = [5e-3, 5e-3, 0.05]
    x0 = np.array([0.8, 0.2, 1.0, 0.0, 0.0, 0.0])
    sim = simulate_closed_loop(Backstepping(robot), ref, x0, 8.0, realise=box_saturation(u_max), dt=0.05,
                               continuous=False, record_dt=1.0)  # fmt: skip
    ctrl = Backstepping(robot, allocator=StubAllocator(u_max))
    x = x0.copy()
    for k in range(8):
        ctrl.step(float(k), x, ref(float(k)))
        u, h = ctrl.history[-1].u, 0.05
        for _ in range(20):
            k1 = averaged_rhs(x, u, robot)
            k2 = averaged_rhs(x + h / 2 * k1, u, robot)
            k3 = averaged_rhs(x + h / 2 * k2, u, robot)
            k4 = averaged_rhs(x + h * k3, u, robot)
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        np.testing.assert_allclose(sim.x[k + 1], x, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(sim.aux[k + 1], ctrl.aux, rtol=1e-7, atol=1e-10)
        np.testing.assert_allclose(sim.v[k], ctrl.history[-1].v, rtol=1e-9, atol=1e-12)


def test_derivation_stages_expand_to_the_derivation():
    import sympy as sp

    from fishlab.symbolic.backstepping import derivation_stages, derive, error_model

    st, d, em = derivation_stages(), derive(), error_model()
    # (14)-(15) as displayed equal the error model derived with time functions
    t = em.t
    names = ("X", "Y", "psi", "X_r", "Y_r", "psi_r")
    funcs = {sp.Function(n, real=True)(t): sp.Symbol(n, real=True) for n in names}
    assert sp.simplify(st.error_model.rhs.doit() - em.e.subs(funcs)) == sp.zeros(3, 1)
    assert sp.simplify(st.rotation.T * st.rotation - sp.eye(3)) == sp.zeros(3, 3)  # (15) is a rotation
    # (23): six equations, the rates of derive()
    assert [eq.rhs for eq in st.aux] == [d.rates[d.sym[f"lambda_{i}"]] for i in range(1, 7)]
    full = st.substitutions
    assert sp.expand(st.V1.subs(full) - d.V1) == 0 and sp.expand(st.V2.subs(full) - d.V2) == 0
    assert sp.expand(st.dV2.subs(full) - d.dV2(d.v)) == 0  # (35) with the derived inputs
    for compact, derived in zip(st.gamma, d.gamma, strict=True):
        assert sp.expand(compact.subs(full) - derived) == 0
    # the compact Gamma_1 differs from the printed (37a) by the missing terms
    assert sp.expand(st.gamma[0].subs(full) - d.gamma_printed[0] - d.missing_design[0]) == 0
