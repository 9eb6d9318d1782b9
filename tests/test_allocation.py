"""Tests of the inner-loop allocation, eq. (39) (fishlab.control.allocation)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from fishlab.control import Allocation, allocate
from fishlab.control.allocation import (
    AllocationSettings,
    allocation_cost,
    attainable_set,
    exhaustive_reference,
    random_targets,
)
from fishlab.control.common import FinCommand
from fishlab.fins import averaged_fin_forces
from fishlab.model import BeatPair, UnitScaling, fin_inputs
from fishlab.params import FinBeat, ParameterError, RobotParams, data_path

ROBOT = RobotParams.paper()
N_TARGETS = 200
REL_TOL = 1e-4  # the bound: fast never worse than the reference by more than 1e-4
ABS_TOL = 1e-10  # costs are ~1e-1 .. 1e10; 1e-10 only matters for exactly producible targets


class SmoothScaling:
    """A smooth, side- and component-dependent synthetic scaling K(gamma_A, zeta) for tests."""

    def factors(self, beat: FinBeat, side: str):
        s = math.log(beat.zeta)
        a = beat.gammaA
        if side == "right":
            return (1.0 + 0.3 * a - 0.1 * s, 0.8 + 0.2 * math.cos(s) * a, 1.1 - 0.25 * a * a + 0.05 * s)
        return (0.9 + 0.2 * a + 0.1 * s * s, 1.2 - 0.3 * a, 0.95 + 0.2 * math.sin(2 * a) - 0.05 * s)


def _beats(alloc: Allocation) -> BeatPair:
    return BeatPair(ROBOT.beat(alloc.gamma_AR, alloc.zeta_f), ROBOT.beat(alloc.gamma_AL, alloc.zeta_f))


def _check_result(alloc: Allocation, v, scaling=None, solver="fast"):
    assert alloc.solver == solver
    assert 0.0 <= alloc.gamma_AR <= ROBOT.amplitude_max
    assert 0.0 <= alloc.gamma_AL <= ROBOT.amplitude_max
    assert ROBOT.zeta_min <= alloc.zeta_f <= ROBOT.zeta_max
    assert alloc.u.shape == (3,)
    np.testing.assert_array_equal(alloc.u, fin_inputs(_beats(alloc), ROBOT, scaling))
    assert alloc.cost == pytest.approx(allocation_cost(alloc.u, v), rel=1e-12, abs=1e-300)
    assert math.isfinite(alloc.solve_time) and alloc.solve_time > 0


@pytest.fixture(scope="module")
def targets():
    return random_targets(ROBOT, N_TARGETS, seed=2026)


@pytest.fixture(scope="module")
def solved(targets):
    """(fast, reference) for every target; the reference's least cost (no tie-break)."""
    return [(allocate(v, ROBOT), exhaustive_reference(v, ROBOT, tie_break=False)) for v in targets]


def _band(j_min):
    s = AllocationSettings.default()
    return (1.0 + s.tie_rel_tol) * j_min + s.tie_abs_tol


# --- settings -----------------------------------------------------------------------------------
def test_settings_are_the_papers_weights():
    s = AllocationSettings.default()
    assert (s.q_x, s.q_y, s.q_w) == (700.0, 690.0, 640000.0)
    assert s.ga_population_size >= 4 and s.ga_generations >= 1


def test_settings_file_is_validated(tmp_path):
    text = data_path("allocation.toml").read_text()
    bad = tmp_path / "neg.toml"
    bad.write_text(text.replace("q_w = 640000.0", "q_w = -1.0"))
    with pytest.raises(ParameterError, match=r"\[weights\] q_w"):
        AllocationSettings.from_toml(bad)
    unknown = tmp_path / "unknown.toml"
    unknown.write_text(text.replace("q_x = 700.0", "q_x = 700.0\nq_z = 1.0"))
    with pytest.raises(ParameterError, match="unknown key 'q_z'"):
        AllocationSettings.from_toml(unknown)
    frac = tmp_path / "frac.toml"
    frac.write_text(text.replace("population_size = 50", "population_size = 50.5"))
    with pytest.raises(ParameterError, match="population_size"):
        AllocationSettings.from_toml(frac)


# --- input validation -------------------------------------------------------------------------
@pytest.mark.parametrize(
    "v", [[np.nan, 0, 0], [0, np.inf, 0], [0, 0], [[0, 0, 0]], np.zeros(4), "abc", None, [0, 0, "x"]]
)
def test_bad_target_raises(v):
    with pytest.raises(ValueError):
        allocate(v, ROBOT)
    with pytest.raises(ValueError):
        exhaustive_reference(v, ROBOT)


def test_bad_arguments_raise():
    with pytest.raises(ValueError, match="solver"):
        allocate([0, 0, 0], ROBOT, solver="newton")
    with pytest.raises(ValueError, match="weights"):
        allocate([0, 0, 0], ROBOT, weights=(1.0, -1.0, 1.0))
    with pytest.raises(ValueError, match="weights"):
        allocate([0, 0, 0], ROBOT, weights=(1.0, 1.0))
    with pytest.raises(ValueError, match="seed"):
        allocate([0, 0, 0], ROBOT, solver="ga", seed=-1)
    with pytest.raises(ValueError, match="period"):
        allocate([0, 0, 0], ROBOT, period=0.0)
    with pytest.raises(ValueError, match="gamma0"):
        allocate([0, 0, 0], ROBOT, gamma0=float("nan"))
    with pytest.raises(ValueError, match="scaling"):
        allocate([0, 0, 0], ROBOT, scaling=object())
    with pytest.raises(ValueError, match="n must be"):
        attainable_set(ROBOT, n=1)


# --- the fast solver against the exhaustive reference -----------------------------------------
def test_targets_cover_unattainable_and_producible(targets, solved):
    costs = np.array([ref.cost for _, ref in solved])
    assert len(targets) >= 200
    assert np.sum(costs < 1e-12) >= 50  # exactly producible targets
    assert np.sum(costs > 1e3) >= 40  # far outside what the fins can produce
    span = np.max(np.abs(attainable_set(ROBOT, n=9)), axis=0)
    assert np.sum(np.any(np.abs(targets) > 10 * span, axis=1)) >= 40


def test_fast_never_worse_than_reference(targets, solved):
    """The least cost fast finds is never worse than the reference's (1e-4); what it returns
    lies in the tie-break band of that least cost (decision 8)."""
    worst = 0.0
    for v, (fast, ref) in zip(targets, solved, strict=True):
        _check_result(fast, v)
        _check_result(ref, v, solver="reference")
        assert fast.min_cost <= ref.cost * (1.0 + REL_TOL) + ABS_TOL, (v, fast, ref)
        assert fast.min_cost <= fast.cost <= _band(fast.min_cost), (v, fast)
        assert ref.min_cost == ref.cost
        if ref.cost > 1e-6:
            worst = max(worst, fast.min_cost / ref.cost - 1.0)
    assert worst <= REL_TOL


def test_exactly_producible_targets_are_recovered():
    rng = np.random.default_rng(11)
    recovered = 0
    n = 40
    for _ in range(n):
        amp_r, amp_l = rng.uniform(0.0, ROBOT.amplitude_max, size=2)
        zeta = math.exp(rng.uniform(math.log(ROBOT.zeta_min), math.log(ROBOT.zeta_max)))
        v = fin_inputs(BeatPair(ROBOT.beat(amp_r, zeta), ROBOT.beat(amp_l, zeta)), ROBOT)
        tied = allocate(v, ROBOT)  # the tie-break may spend the band's abs_tol
        assert tied.min_cost < 1e-12 and tied.cost <= _band(tied.min_cost)
        alloc = allocate(v, ROBOT, tie_break=False)
        assert alloc.cost < 1e-12
        np.testing.assert_allclose(alloc.u, v, rtol=0, atol=1e-8)
        close = max(
            abs(alloc.gamma_AR - amp_r), abs(alloc.gamma_AL - amp_l), abs(math.log(alloc.zeta_f / zeta))
        )
        recovered += close < 1e-5
    # (39) can have two exact preimages (the map (gamma_AR, gamma_AL, zeta) -> u is not
    # injective everywhere); the original setting is found in nearly all cases
    assert recovered >= 0.9 * n


def test_mirror_symmetry():
    """Swapping the fins flips u2 and u3: the mirrored target gets the mirrored allocation."""
    for v in random_targets(ROBOT, 12, seed=5):
        a = allocate(v, ROBOT)
        b = allocate(v * np.array([1.0, -1.0, -1.0]), ROBOT)
        assert b.min_cost == pytest.approx(a.min_cost, rel=1e-6, abs=1e-12)
        # the tie-break too: the mirrored target gets the mirrored least amplitude
        assert _amp2(b) == pytest.approx(_amp2(a), rel=1e-4, abs=1e-9)


def test_zero_target_is_fins_still_or_exact():
    alloc = allocate(np.zeros(3), ROBOT)
    assert alloc.cost < 1e-20
    np.testing.assert_allclose(alloc.u, 0.0, atol=1e-12)


def test_far_outside_saturates_at_bounds():
    v = np.array([10.0, 0.0, 100.0])  # far more thrust and yaw than the fins can give
    alloc = allocate(v, ROBOT, tie_break=False)
    assert alloc.gamma_AR == pytest.approx(ROBOT.amplitude_max)
    assert alloc.zeta_f == pytest.approx(ROBOT.zeta_max)
    ref = exhaustive_reference(v, ROBOT, tie_break=False)
    assert alloc.cost <= ref.cost * (1 + REL_TOL)


def test_determinism(targets):
    for v in targets[:8]:
        a, b = allocate(v, ROBOT), allocate(v, ROBOT)
        assert (a.gamma_AR, a.gamma_AL, a.zeta_f, a.cost) == (b.gamma_AR, b.gamma_AL, b.zeta_f, b.cost)
        np.testing.assert_array_equal(a.u, b.u)


def test_defaults_are_the_robots_and_unit_scaling_is_none(targets):
    v = targets[5]
    a = allocate(v, ROBOT)
    b = allocate(
        v, ROBOT, scaling=UnitScaling(), gamma0=ROBOT.gamma0, period=ROBOT.period, weights=(700, 690, 640000)
    )
    assert (a.gamma_AR, a.gamma_AL, a.zeta_f, a.cost) == (b.gamma_AR, b.gamma_AL, b.zeta_f, b.cost)


def test_weights_change_the_solution():
    v = np.array([0.06, 0.03, 0.5])  # unattainable: the weights decide the compromise
    w_b = (700.0, 690.0, 1.0)
    a = allocate(v, ROBOT, tie_break=False)
    b = allocate(v, ROBOT, weights=w_b, tie_break=False)
    assert b.cost == pytest.approx(allocation_cost(b.u, v, w_b), rel=1e-12)
    assert (a.gamma_AR, a.gamma_AL, a.zeta_f) != (b.gamma_AR, b.gamma_AL, b.zeta_f)
    # each is optimal for its own weights
    assert allocation_cost(a.u, v) <= allocation_cost(b.u, v)
    assert allocation_cost(b.u, v, w_b) <= allocation_cost(a.u, v, w_b)


def test_non_default_bias_and_period():
    gamma0, period = math.radians(60.0), 0.8
    v = np.array([0.01, 0.005, 0.3])
    alloc = allocate(v, ROBOT, gamma0=gamma0, period=period)
    ref = exhaustive_reference(v, ROBOT, gamma0=gamma0, period=period, tie_break=False)
    pair = BeatPair(
        FinBeat(gamma0, alloc.gamma_AR, period, alloc.zeta_f),
        FinBeat(gamma0, alloc.gamma_AL, period, alloc.zeta_f),
    )
    np.testing.assert_array_equal(alloc.u, fin_inputs(pair, ROBOT))
    assert alloc.min_cost <= ref.cost * (1 + REL_TOL) + ABS_TOL
    assert alloc.cost <= _band(alloc.min_cost)


def test_result_is_frozen_and_converts_to_command():
    alloc = allocate([0.01, 0.0, 0.2], ROBOT)
    with pytest.raises(AttributeError):
        alloc.cost = 0.0  # type: ignore[misc]
    with pytest.raises(ValueError):
        alloc.u[0] = 1.0
    cmd = alloc.command()
    assert isinstance(cmd, FinCommand)
    assert (cmd.gamma_AR, cmd.gamma_AL, cmd.zeta, cmd.solve_time) == (
        alloc.gamma_AR, alloc.gamma_AL, alloc.zeta_f, alloc.solve_time,
    )  # fmt: skip


# --- non-constant scaling ---------------------------------------------------------------------
def test_scaled_problem_against_reference():
    scaling = SmoothScaling()
    for v in random_targets(ROBOT, 16, seed=9, scaling=scaling):
        fast = allocate(v, ROBOT, scaling=scaling)
        ref = exhaustive_reference(v, ROBOT, scaling=scaling, tie_break=False)
        _check_result(fast, v, scaling=scaling)
        _check_result(ref, v, scaling=scaling, solver="reference")
        assert fast.min_cost <= ref.cost * (1.0 + REL_TOL) + ABS_TOL, (v, fast, ref)
        assert fast.cost <= _band(fast.min_cost)


# --- the paper's GA and the SciPy optimizer ----------------------------------------------------
def test_ga_is_seeded_bounded_and_never_better_than_fast(targets):
    subset = targets[:10]  # all four kinds of target
    for v in subset:
        ga = allocate(v, ROBOT, solver="ga", tie_break=False)
        _check_result(ga, v, solver="ga")
        fast = allocate(v, ROBOT)
        assert fast.min_cost <= ga.cost * (1.0 + 1e-9) + ABS_TOL, (v, fast, ga)
    again = allocate(subset[1], ROBOT, solver="ga")
    first = allocate(subset[1], ROBOT, solver="ga", seed=AllocationSettings.default().ga_seed)
    assert (again.gamma_AR, again.gamma_AL, again.zeta_f) == (first.gamma_AR, first.gamma_AL, first.zeta_f)


def test_scipy_solver(targets):
    for v in targets[1:4]:
        de = allocate(v, ROBOT, solver="scipy")
        _check_result(de, v, solver="scipy")
        assert allocate(v, ROBOT).min_cost <= de.cost * (1.0 + 1e-9) + ABS_TOL


# --- attainable set ----------------------------------------------------------------------------
def test_attainable_set():
    n = 7
    pts = attainable_set(ROBOT, n=n)
    assert pts.shape == (n**3, 3)
    assert np.all(np.isfinite(pts))
    # the extreme forward thrust: both fins at full amplitude, zeta_max
    full = ROBOT.beat(ROBOT.amplitude_max, ROBOT.zeta_max)
    fx = 2 * averaged_fin_forces(full, ROBOT, "right")[0]
    assert np.max(pts[:, 0]) == pytest.approx(fx, rel=1e-12)
    assert np.min(pts[:, 0]) == pytest.approx(-fx, rel=1e-12)
    # mirror symmetry of the set: (u1, u2, u3) attainable <=> (u1, -u2, -u3) attainable
    mirrored = pts * np.array([1.0, -1.0, -1.0])
    key = {tuple(np.round(p, 12)) for p in pts}
    assert all(tuple(np.round(p, 12)) in key for p in mirrored)
    # every allocation of a target inside the set reproduces it
    v = pts[123]
    assert allocate(v, ROBOT, tie_break=False).cost < 1e-12


def test_settings_replace_validation():
    s = AllocationSettings.default()
    with pytest.raises(ParameterError, match="n_polish"):
        replace(s, fast_n_polish=0)


def test_identified_scaling_against_reference():
    """The project's identified K (data/scaling.toml; a kink at zeta = 1 from its |log zeta|
    term): fast is never worse than the reference and reproduces fin_inputs with that K."""
    from fishlab.scaling import default_scaling

    scaling = default_scaling()
    for v in random_targets(ROBOT, 24, seed=31, scaling=scaling):
        fast = allocate(v, ROBOT, scaling=scaling)
        ref = exhaustive_reference(v, ROBOT, scaling=scaling, tie_break=False)
        _check_result(fast, v, scaling=scaling)
        assert fast.min_cost <= ref.cost * (1.0 + REL_TOL) + ABS_TOL, (v, fast, ref)
        assert fast.cost <= _band(fast.min_cost)


# --- the tie-break (decision 8) ---------------------------------------------------------------
VARIANT = ROBOT.with_slender_body_yaw_inertia()


def _grid_solutions(v, robot, n=41):
    """Cost (39) and ``gamma_AR^2 + gamma_AL^2`` of every node of an ``n^3`` grid (K = 1)."""
    u = attainable_set(robot, n=n)  # zeta slowest, then gamma_AR, then gamma_AL
    amps = np.linspace(0.0, robot.amplitude_max, n)
    amp2 = np.tile((amps[:, None] ** 2 + amps[None, :] ** 2).ravel(), n)
    return ((u - v) ** 2) @ AllocationSettings.default().weights, amp2


def _amp2(alloc):
    return alloc.gamma_AR**2 + alloc.gamma_AL**2


@pytest.mark.parametrize("robot", [ROBOT, VARIANT], ids=["table_i", "slender_body_yaw"])
def test_tie_break_least_amplitude_within_the_band(robot):
    """On random targets: the cost is within the band of the exhaustive reference's least cost,
    no node of a dense grid inside the band has less amplitude, and fast and the independent
    yardstick (which does the same tie-break by other means) agree on the amplitude to 0.1 % on at
    least 10 of the 12 targets. In the band of 1.1 the least-amplitude point is not always found by
    either: on the others one of them lands up to 4 % above the other (fast at most 2 % above)."""
    agree = 0
    for v in random_targets(robot, 12, seed=77):
        fast = allocate(v, robot)
        ref = exhaustive_reference(v, robot)
        assert ref.min_cost <= ref.cost <= _band(ref.min_cost)
        assert fast.cost <= _band(ref.min_cost * (1.0 + REL_TOL) + ABS_TOL), (v, fast, ref)
        cost, amp2 = _grid_solutions(v, robot)
        inside = cost <= _band(min(fast.min_cost, ref.min_cost)) * (1.0 - 1e-9)
        if inside.any():
            assert _amp2(fast) <= amp2[inside].min() + 1e-9, (v, fast)
            assert _amp2(ref) <= amp2[inside].min() + 1e-9, (v, ref)
        agree += _amp2(fast) == pytest.approx(_amp2(ref), rel=1e-3, abs=1e-9)
        assert _amp2(fast) <= 1.02 * _amp2(ref) + 1e-9, (v, fast, ref)
    assert agree >= 10


def test_tie_break_off_returns_the_minimiser(targets):
    for v in targets[:24]:
        plain = allocate(v, ROBOT, tie_break=False)
        tied = allocate(v, ROBOT)
        assert plain.min_cost == plain.cost
        # the same minimisation first (its cost from the polynomial form of (11)-(13): to rounding)
        assert tied.min_cost == pytest.approx(plain.cost, rel=1e-12, abs=1e-20)
        assert tied.cost <= _band(tied.min_cost)
        assert plain.cost <= tied.cost * (1.0 + 1e-12) + 1e-20
        assert _amp2(tied) <= _amp2(plain)


@pytest.mark.parametrize("scaling", [None, "identified", "smooth"])
@pytest.mark.parametrize("tie_break", [True, False])
def test_fast_trace_is_the_same_computation(scaling, tie_break):
    """solve_fast's optional trace records its decisions and changes nothing: bitwise the same result."""
    import time

    from fishlab.control.allocation.fast import solve_fast
    from fishlab.control.allocation.problem import problem_context
    from fishlab.scaling import controller_scaling

    k = {"identified": controller_scaling(), "smooth": SmoothScaling()}.get(scaling)
    settings = AllocationSettings.default()
    ctx = problem_context(ROBOT, k, ROBOT.gamma0, ROBOT.period)
    for v in random_targets(ROBOT, 6, seed=11, scaling=k):
        trace = {}
        traced = solve_fast(ctx, v, settings.weights, settings, time.perf_counter(), tie_break, trace=trace)
        plain = allocate(v, ROBOT, scaling=k, tie_break=tie_break)
        assert (traced.gamma_AR, traced.gamma_AL, traced.zeta_f, traced.cost, traced.min_cost) == (
            plain.gamma_AR, plain.gamma_AL, plain.zeta_f, plain.cost, plain.min_cost)  # fmt: skip
        assert trace["tie_break"] is tie_break and trace["candidates"].shape[1] == 4
        assert trace["j_min"] == pytest.approx(plain.min_cost, rel=1e-12, abs=1e-20)
        if tie_break:
            assert trace["band"] == pytest.approx(_band(trace["j_min"]), rel=1e-15)
            assert trace["starts"][0][0] == "minimiser" and len(trace["per_start"]) == len(trace["starts"])
            q = trace["returned"]
            np.testing.assert_allclose([math.sqrt(max(q[0], 0)), math.sqrt(max(q[1], 0)), q[2]],
                                       [plain.gamma_AR, plain.gamma_AL, plain.zeta_f], rtol=0, atol=1e-12)


def test_tie_break_leaves_the_amplitude_bound_in_the_valley():
    """A beat of the slender-body variant's closed loop: the minimiser of (39) holds the right
    fin at the 40 deg bound at zeta_f = 2.7; within the 1 % band a smaller beat at zeta_max
    does nearly as well (the valley along which a larger zeta_f trades for amplitude)."""
    v = np.array([0.04849198, -0.01037577, 0.04985152])
    plain = allocate(v, VARIANT, tie_break=False)
    tied = allocate(v, VARIANT)
    assert plain.gamma_AR == pytest.approx(VARIANT.amplitude_max) and plain.zeta_f < 2.8
    assert tied.zeta_f == pytest.approx(VARIANT.zeta_max)
    assert max(tied.gamma_AR, tied.gamma_AL) < math.radians(35.0)
    assert tied.cost <= _band(plain.cost)


def test_tie_break_fast_and_ga_agree(targets):
    """The GA's result, post-processed the same way (polish, then the band), lies in its own band;
    where the GA found fast's least cost, it returns fast's least amplitude."""
    same = agree = 0
    subset = targets[:12]
    for v in subset:
        fast = allocate(v, ROBOT)
        ga = allocate(v, ROBOT, solver="ga")
        _check_result(ga, v, solver="ga")
        assert ga.min_cost <= ga.cost <= _band(ga.min_cost)
        assert fast.min_cost <= ga.min_cost * (1.0 + 1e-9) + ABS_TOL
        if ga.min_cost <= fast.min_cost * (1.0 + 1e-4) + 1e-12:  # the GA found the same minimum
            same += 1
            agree += _amp2(ga) == pytest.approx(_amp2(fast), rel=1e-3, abs=1e-9)
    assert same >= 5 and agree == same


def test_tie_break_settings_are_validated(tmp_path):
    text = data_path("allocation.toml").read_text()
    bad = tmp_path / "tie.toml"
    bad.write_text(text.replace("rel_tol = 0.1 ", "rel_tol = 0.2 "))
    with pytest.raises(ParameterError, match=r"\[tie_break\] rel_tol = 0.2 must be in \[0, 0.1\]"):
        AllocationSettings.from_toml(bad)
    s = AllocationSettings.default()
    off = replace(s, tie_rel_tol=0.0, tie_abs_tol=0.0)
    assert off.tie_rel_tol == 0.0
    with pytest.raises(ParameterError, match="abs_tol"):
        replace(s, tie_abs_tol=-1e-9)


def test_identified_scaling_is_evaluated_in_closed_form():
    """The fast solver's model of (39) with the identified K (kernels.K_POLY) equals fin_inputs
    with that K to rounding, so it needs no defect correction."""
    from fishlab.control.allocation import fast, kernels, problem
    from fishlab.scaling import default_scaling

    scaling = default_scaling()
    settings = AllocationSettings.default()
    ctx = problem.problem_context(ROBOT, scaling, ROBOT.gamma0, ROBOT.period)
    tables = fast.fast_tables(ctx, settings.fast_n_zeta_scaled, settings.fast_n_amplitude_scaled)
    assert tables.kmode == kernels.K_POLY and tables.exact
    rng = np.random.default_rng(4)
    model, work = tables.model(np.zeros(3), settings.weights), kernels.make_work()
    r, jac = np.empty(3), np.empty((3, 3))
    for _ in range(50):
        amp = rng.uniform(0.0, ROBOT.amplitude_max, 2)
        zeta = math.exp(rng.uniform(math.log(ROBOT.zeta_min), math.log(ROBOT.zeta_max)))
        kernels.residual(np.array([amp[0] ** 2, amp[1] ** 2, zeta]), model, r, jac, work)
        u = fin_inputs(BeatPair(ROBOT.beat(amp[0], zeta), ROBOT.beat(amp[1], zeta)), ROBOT, scaling)
        np.testing.assert_allclose(r / np.sqrt(settings.weights), u, rtol=1e-12, atol=1e-15)


def _kernel_problem(scaling, seed):
    """Tables, a model of a random target and fresh scratch for the kernels with ``scaling``."""
    from fishlab.control.allocation import fast, kernels, problem

    settings = AllocationSettings.default()
    ctx = problem.problem_context(ROBOT, scaling, ROBOT.gamma0, ROBOT.period)
    tables = fast.fast_tables(ctx, settings.fast_n_zeta_scaled, settings.fast_n_amplitude_scaled)
    v = random_targets(ROBOT, 4, seed, scaling)[seed % 4]
    return ctx, tables, tables.model(v, settings.weights), kernels.make_work()


def _random_point(ctx, rng):
    return np.array([rng.uniform(0.0, ctx.amp_max**2), rng.uniform(0.0, ctx.amp_max**2),
                     math.exp(rng.uniform(math.log(ctx.zeta_min), math.log(ctx.zeta_max)))])  # fmt: skip


@pytest.mark.parametrize("kind", ["identified", "interpolated"])
def test_kernel_fd_hessian_is_bitwise_the_full_central_differences(kind):
    """kernels._second_order_fd recomputes only the fin a step changes (and reuses zeta-only
    terms); it adds to H exactly what central differences of full _residual calls add."""
    from fishlab.control.allocation import kernels
    from fishlab.scaling import controller_scaling

    scaling = controller_scaling() if kind == "identified" else SmoothScaling()
    ctx, _, model, work = _kernel_problem(scaling, 3)
    lo = np.array([0.0, 0.0, ctx.zeta_min])
    hi = np.array([ctx.amp_max**2, ctx.amp_max**2, ctx.zeta_max])
    m = model
    rng = np.random.default_rng(11)
    r, jac, rt, jp, jm = np.empty(3), np.empty((3, 3)), np.empty(3), np.empty((3, 3)), np.empty((3, 3))
    for n in range(40):
        p = _random_point(ctx, rng)
        if n % 10 == 0:
            p[n % 20 // 10] = 0.0  # a fin at rest
        kernels.residual(p, m, r, jac, work)
        for free in ([1.0, 1.0, 0.0], [1.0, 1.0, 1.0], [1.0, 0.0, 1.0], [0.0, 1.0, 1.0], [0.0, 0.0, 1.0]):
            free = np.array(free)
            H = np.outer(np.arange(3.0), np.arange(3.0)) + 0.25
            kernels._second_order_fd(p, r, m.v, m.sq_w, m.coef, m.kmode, m.k_right, m.k_left, m.kpoly,
                                     m.grid, work.kbuf, work.wbuf, work.zc, free, lo, hi, np.empty(3),
                                     np.empty(3), np.empty((3, 3)), np.empty((3, 3)), H)  # fmt: skip
            expected = np.outer(np.arange(3.0), np.arange(3.0)) + 0.25
            for j in range(3):  # the former loop: two full residuals per free variable
                if free[j] == 0.0:
                    continue
                eps = 1e-7 * (hi[j] - lo[j])
                for sign, out in ((1.0, jp), (-1.0, jm)):
                    q = p.copy()
                    q[j] = p[j] + eps if sign > 0 else p[j] - eps
                    kernels.residual(q, m, rt, out, work)
                for i in range(3):
                    if free[i] == 0.0:
                        continue
                    acc = 0.0
                    for k in range(3):
                        acc += r[k] * (jp[k, i] - jm[k, i]) / (2.0 * eps)
                    expected[i, j] += 0.5 * acc
                    expected[j, i] += 0.5 * acc
            assert np.array_equal(H, expected), (kind, p, free)


def test_kernel_cached_zeta_terms_are_bitwise_poly_k():
    """The closed-form K from the per-zeta cache (kernels._zeta_terms, _poly_k_at) is bitwise
    kernels.poly_k, and a residual with a warm cache is bitwise one with an empty cache."""
    from fishlab.control.allocation import kernels
    from fishlab.scaling import controller_scaling

    ctx, tables, model, work = _kernel_problem(controller_scaling(), 1)
    rng = np.random.default_rng(5)
    kbuf, kref = np.empty((6, 3)), np.empty((6, 3))
    r1, j1, r2, j2 = np.empty(3), np.empty((3, 3)), np.empty(3), np.empty((3, 3))
    zc = np.full((2, kernels._ZC_SIZE), np.nan)
    for n in range(200):
        zeta = 1.0 if n == 0 else math.exp(rng.uniform(math.log(ctx.zeta_min), math.log(ctx.zeta_max)))
        amp = rng.uniform(0.0, 1.2 * ctx.amp_max)  # beyond the bound too (x is clipped at 1)
        kernels._zeta_terms(zeta, kernels.K_POLY, tables.kpoly, zc, 0)
        kernels._poly_k_at(tables.kpoly, zc[0], amp, kbuf, 0, True)
        kernels.poly_k(tables.kpoly, math.log(zeta), amp, kref, 0)
        assert np.array_equal(kbuf[:3], kref[:3])
        p = _random_point(ctx, rng)
        f1 = kernels.residual(p, model, r1, j1, work)  # empties the cache first
        m = model
        # the cache now holds p's zeta
        f2 = kernels._residual(p, m.v, m.sq_w, m.coef, m.kmode, m.k_right, m.k_left, m.kpoly, m.grid, r2, j2,
                               work.kbuf, work.wbuf, work.zc)  # fmt: skip
        assert f1 == f2 and np.array_equal(r1, r2) and np.array_equal(j1, j2)


def test_kernel_pinned_zeta_solve_is_the_general_one():
    """kernels._solve_first_two (zeta pinned) gives _solve_small's numbers with free = (1, 1, 0),
    pivoting and singular systems included."""
    from fishlab.control.allocation import kernels

    rng = np.random.default_rng(9)
    free = np.array([1.0, 1.0, 0.0])
    for n in range(2000):
        mat = rng.normal(size=(3, 3)) * 10.0 ** rng.integers(-8, 8, size=(3, 3))
        if n % 50 == 0:
            mat[:2, :2] = [[1.0, 2.0], [2.0, 4.0]]  # singular after elimination
        elif n % 50 == 1:
            mat[:2, 0] = 0.0  # no pivot
        rhs = rng.normal(size=3)
        out, ref = np.full(3, np.nan), np.full(3, np.nan)
        ok = kernels._solve_first_two(mat, rhs, out)
        assert ok == kernels._solve_small(mat, rhs, free, ref, np.empty((3, 4)))
        if ok:
            assert np.array_equal(out, ref)


def test_kernel_argmin_is_numpys():
    """kernels._argmin returns np.argmin's index: the first least value, the first NaN if any."""
    from fishlab.control.allocation import kernels

    rng = np.random.default_rng(2)
    for n in range(500):
        row = rng.integers(0, 6, size=int(rng.integers(1, 60))).astype(float)  # ties
        if n % 5 == 0:
            row[rng.integers(0, row.size)] = np.nan
        if n % 7 == 0:
            row[rng.integers(0, row.size)] = -np.inf
        assert kernels._argmin(row) == int(np.argmin(row))



def test_kernel_resumed_polish_is_bitwise_a_run_from_the_start():
    """kernels.polish resumed from the record of a shorter run from the same start (fewer
    iterations, larger rtol: the zeta profile's runs, which the 1-D search resumes) ends bitwise
    where a run from the start ends: point, cost, residuals and Jacobian."""
    from fishlab.control.allocation import kernels
    from fishlab.scaling import controller_scaling

    ctx, _, model, work = _kernel_problem(controller_scaling(), 1)
    rng = np.random.default_rng(8)
    ws = work.ws
    n_resumed = 0
    for n in range(120):
        start = _random_point(ctx, rng)
        if n % 6 == 0:
            start[n % 12 // 6] = 0.0  # a fin at rest
        z = start[2]
        lo, hi = np.array([0.0, 0.0, z]), np.array([ctx.amp_max**2, ctx.amp_max**2, z])
        short_iter, short_rtol = (20, 1e-8) if n % 3 else (int(rng.integers(1, 6)), 1e-6)
        q = start.copy()
        f = kernels.polish(q, lo, hi, model, short_iter, work, short_rtol)
        rec = np.empty(kernels._CK_LEN)
        kernels._save_run(ws, start[0], start[1], q, f, rec)
        q_ref = start.copy()
        f_ref = kernels.polish(q_ref, lo, hi, model, 40, work, 1e-15)
        r_ref, j_ref = ws[0].copy(), ws[9:12].copy()
        kernels._load_run(ws, rec)
        q_res = start.copy()
        f_res = kernels.polish(q_res, lo, hi, model, 40, work, 1e-15)
        assert ws[33, 0] == 0.0  # the resumption is used once
        assert np.float64(f_res).tobytes() == np.float64(f_ref).tobytes(), n
        assert q_res.tobytes() == q_ref.tobytes() and ws[0].tobytes() == r_ref.tobytes(), n
        assert ws[9:12].tobytes() == j_ref.tobytes(), n
        n_resumed += rec[6] > 0
    assert n_resumed > 60


def _plain_grid_scan(right, left, i, v, w):
    """The grid scan of one zeta node as it was: every row, np.argmin's index."""
    c_best, j_best, k_best = np.inf, 0, 0
    for j in range(right.shape[1]):
        with np.errstate(invalid="ignore", over="ignore"):  # inf - inf, 0 * inf: NaN, as in the kernel
            e = (right[i, j] - v) + left[i]
            row = w[0] * e[:, 0] * e[:, 0] + w[1] * e[:, 1] * e[:, 1] + w[2] * e[:, 2] * e[:, 2]
        k = int(np.argmin(row))
        if row[k] < c_best:
            c_best, j_best, k_best = row[k], j, k
    return c_best, j_best, k_best


def test_kernel_grid_scan_skips_only_rows_that_cannot_win():
    """kernels._grid_scan (a given row first, rows skipped by the yaw term's bound, argmin only of
    rows that would win) finds bitwise the best pair of the plain scan: on the solver's tables,
    with ties, with the left yaw inputs falling, not monotone, NaN or infinite, and with weights
    that disable the bound."""
    from fishlab.control.allocation import kernels
    from fishlab.scaling import controller_scaling

    _, tables, _, _ = _kernel_problem(controller_scaling(), 2)
    rng = np.random.default_rng(4)
    targets = random_targets(ROBOT, 40, 7, controller_scaling())
    for n in range(200):
        right, left = tables.right.copy(), tables.left.copy()
        v = targets[n % len(targets)] * rng.uniform(0.5, 1.5, size=3)
        w = np.array(AllocationSettings.default().weights, dtype=float)
        if n % 8 == 1:
            left = left[:, ::-1].copy()  # yaw inputs falling along k
        elif n % 8 == 2:
            left[:, rng.integers(0, left.shape[1]), 2] *= -3.0  # not monotone
        elif n % 8 == 3:
            left[rng.integers(0, left.shape[0]), rng.integers(0, left.shape[1]), rng.integers(0, 3)] = np.nan
            right[rng.integers(0, right.shape[0]), rng.integers(0, right.shape[1]), 2] = np.nan
        elif n % 8 == 4:
            left[:, -1, 2] = np.inf
            right[:, 0, 2] = -np.inf
        elif n % 8 == 5:
            right = np.round(right * 50.0) / 50.0  # ties
            left = np.round(left * 50.0) / 50.0
            v = np.round(v * 50.0) / 50.0
        elif n % 8 == 6:
            w = w * np.array([rng.choice([-1.0, 0.0, 1.0]), 1.0, rng.choice([0.0, np.inf, 1.0])])
        left_t = np.ascontiguousarray(left.transpose(0, 2, 1))
        row = np.empty(left.shape[1])
        j0 = 0
        for i in range(right.shape[0]):
            if n % 3 == 2:
                j0 = int(rng.integers(-2, right.shape[1] + 2))  # any row first (out of range: 0)
            got = kernels._grid_scan(right, left_t, i, v[0], v[1], v[2], w[0], w[1], w[2], row, j0)
            want = _plain_grid_scan(right, left, i, v, w)
            assert got[1:] == want[1:], (n, i)
            assert np.float64(got[0]).tobytes() == np.float64(want[0]).tobytes(), (n, i)
            j0 = got[1]  # as zeta_profile: the previous node's best row first

# --- beyond the paper: free biases --------------------------------------------------------------
def test_free_bias_reaches_a_sway_target_the_fixed_bias_cannot():
    """With gamma_0 fixed the sway input is tied to the yaw input; freeing the biases tilts each
    fin's force, so forward thrust with sideways force and no yaw becomes exact."""
    from fishlab.control.allocation.bias import free_bias_inputs
    from fishlab.control.allocation.problem import problem_context

    v = np.array([0.01, 0.01, 0.0])
    fixed = allocate(v, ROBOT)
    free = allocate(v, ROBOT, bias="free")
    assert fixed.gamma0R is None and fixed.min_cost > 0.05  # the sway cannot be had
    assert free.solver == "free-bias" and free.cost < 1e-12
    np.testing.assert_allclose(free.u, v, atol=1e-9)
    for amp, bias in ((free.gamma_AR, free.gamma0R), (free.gamma_AL, free.gamma0L)):
        assert 0.0 <= amp <= ROBOT.amplitude_max
        assert ROBOT.servo_min - 1e-12 <= bias - amp and bias + amp <= ROBOT.servo_max + 1e-12
    ctx = problem_context(ROBOT, None, ROBOT.gamma0, ROBOT.period)
    np.testing.assert_array_equal(
        free.u, free_bias_inputs(ctx, free.gamma_AR, free.gamma_AL, free.zeta_f, free.gamma0R, free.gamma0L)
    )
    pair = free.command().beats(ROBOT)
    assert (pair.right.gamma0, pair.left.gamma0) == (free.gamma0R, free.gamma0L)
    for beat in (pair.right, pair.left):
        ROBOT.check_beat(beat)


def test_free_bias_is_never_worse_than_the_fixed_bias():
    """The free problem contains the fixed bias: on random targets its least cost is never above
    the fixed-bias solution's, evaluated in the same (untruncated) force model."""
    from fishlab.control.allocation.bias import free_bias_inputs
    from fishlab.control.allocation.problem import problem_context

    ctx = problem_context(ROBOT, None, ROBOT.gamma0, ROBOT.period)
    w = AllocationSettings.default().weights
    for v in random_targets(ROBOT, 24, seed=1):
        fixed = allocate(v, ROBOT, tie_break=False)
        free = allocate(v, ROBOT, bias="free")
        u = free_bias_inputs(ctx, fixed.gamma_AR, fixed.gamma_AL, fixed.zeta_f, ROBOT.gamma0, ROBOT.gamma0)
        assert free.min_cost <= float(w @ (u - v) ** 2) * (1.0 + 1e-6) + 1e-12
        assert free.cost <= _band(free.min_cost)


def test_free_bias_arguments():
    from fishlab.scaling import default_scaling

    with pytest.raises(ValueError, match="bias"):
        allocate([0, 0, 0], ROBOT, bias="tilted")
    with pytest.raises(ValueError, match="scaling=None"):
        allocate([0.01, 0, 0], ROBOT, bias="free", scaling=default_scaling())
    with pytest.raises(ValueError, match="own solver"):
        allocate([0.01, 0, 0], ROBOT, bias="free", solver="ga")
    with pytest.raises(ParameterError, match="gamma0R"):
        FinCommand(0.1, 0.1, 2.0, 0.0, gamma0R=4.0)
    with pytest.raises(ParameterError, match="gamma0L"):
        FinCommand(0.1, 0.1, 2.0, 0.0, gamma0L=-0.1)
    assert FinCommand(0.1, 0.2, 2.0).beats(ROBOT) == BeatPair(ROBOT.beat(0.1, 2.0), ROBOT.beat(0.2, 2.0))


def test_backstepping_allocation_options():
    """The controller passes allocation_options to the allocator; the default is the paper's problem."""
    from fishlab.control import Backstepping
    from fishlab.reference import paper_reference

    ref = paper_reference().sample(10.0)
    state = np.array([ref.X_r + 0.05, ref.Y_r - 0.05, ref.psi_r, 0.0, 0.0, 0.0])
    paper = Backstepping(ROBOT).step(10.0, state, ref)
    free = Backstepping(ROBOT, allocation_options={"bias": "free"}).step(10.0, state, ref)
    assert paper.gamma0R is None and paper.gamma0L is None
    assert free.gamma0R is not None and free.gamma0L is not None
    with pytest.raises(ValueError, match="allocation_options"):
        Backstepping(ROBOT, allocation_options=[("bias", "free")])
