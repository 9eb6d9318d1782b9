"""The closed loop's sensitivity to its initial state (fishlab.experiment.sensitivity, notebook 10)."""

import math

import numpy as np
import pytest

from fishlab.control.allocation import allocate, random_targets
from fishlab.control.allocation.problem import problem_context
from fishlab.experiment import sensitivity as sens
from fishlab.experiment.simulation import Trial, run_trial
from fishlab.reference import paper_reference
from fishlab.scaling import controller_scaling


# --- synthetic trials -------------------------------------------------------------------------------
def _trial(commands, x=None, duration=4.0, frame_rate=10.0):
    """A Trial with the given commands (m, 3) at t_k = k s and positions x(t) (frames at 10 Hz)."""
    commands = np.asarray(commands, dtype=float)
    t = np.arange(round(duration * frame_rate) + 1) / frame_rate
    state = np.zeros((t.size, 6))
    if x is not None:
        state[:, 0] = x(t)
    m = commands.shape[0]
    return Trial(controller="test", reference=paper_reference(), seed=0, duration=duration, scaling="-",
                 measurement="exact", initial_state=state[0].copy(), t=t, state=state,
                 measured=state[:, :3].copy(), estimate=state.copy(), control_t=np.arange(m, dtype=float),
                 commands=commands, solve_times=np.zeros(m), beat_start=np.arange(m, dtype=float),
                 beat_period=np.ones(m), beat_commands=commands.copy(), wall_time=0.0,
                 info={"control_period": 1.0})  # fmt: skip


def test_first_divergence_on_synthetic_trials():
    base = np.tile([0.3, 0.2, 2.0], (4, 1))
    other = base.copy()
    other[1, 0] += 5e-10  # below the tolerance
    other[2, 2] -= 3e-9  # the first step above it
    other[3, 1] += 1.0
    a, b = _trial(base), _trial(other)
    np.testing.assert_allclose(sens.command_difference(a, b), [0.0, 5e-10, 3e-9, 1.0], rtol=1e-6)
    assert sens.first_divergence(a, b) == 2
    assert sens.first_divergence(a, b, tol=0.5) == 3
    assert sens.first_divergence(a, a) is None
    with pytest.raises(ValueError, match="same control steps"):
        sens.command_difference(a, _trial(base[:3]))
    with pytest.raises(ValueError, match="tol"):
        sens.first_divergence(a, b, tol=-1.0)


def test_divergence_growth_rate_and_beat_divergence():
    rate = 0.5
    base = np.tile([0.3, 0.2, 2.0], (4, 1))
    a = _trial(base, lambda t: 0.5 + 0.0 * t)
    b = _trial(base, lambda t: 0.5 + 1e-12 * np.exp(rate * t))
    t, pos, heading = sens.divergence(a, b)
    np.testing.assert_allclose(pos, 1e-12 * np.exp(rate * t), rtol=1e-3)
    assert np.all(heading == 0.0)
    fit = sens.growth_rate(t, pos, 0.5e-12, 1.0)  # the ceiling is never reached: to the end
    assert fit.rate == pytest.approx(rate, rel=1e-3)
    assert fit.doubling_time == pytest.approx(math.log(2) / rate, rel=1e-3)
    assert (fit.t_start, fit.t_end) == (0.0, 4.0)
    i0, i1 = sens.growth_window(t, pos, 0.99e-12 * math.e, 0.99e-12 * math.e**1.5)
    assert t[i0] == pytest.approx(2.0) and t[i1] == pytest.approx(3.0)
    # per step, the largest distance over [t_k, t_k + 1]
    expected = 1e-12 * np.exp(rate * np.arange(1.0, 5.0))
    np.testing.assert_allclose(sens.beat_divergence(a, b), expected, rtol=1e-3)
    with pytest.raises(ValueError, match="floor < ceiling"):
        sens.growth_window(t, pos, 1.0, 0.5)
    assert math.isnan(sens.growth_rate(t, np.zeros_like(t), 1e-12, 1.0).rate)  # bitwise equal states


def test_proportionality_of_synthetic_pairs():
    base = np.tile([0.3, 0.2, 2.0], (4, 1))
    ref = _trial(base, lambda t: 0.5 + 0.0 * t)
    zero = np.zeros(6)
    small = sens.PerturbedPair("backstepping", 0, zero, ref, _trial(base, lambda t: 0.5 + 1e-9 * np.exp(t)))
    large = sens.PerturbedPair("backstepping", 0, zero, ref, _trial(base, lambda t: 0.5 + 1e-7 * np.exp(t)))
    ratio, steps = sens.proportionality(small, large, below=1e-5)
    assert ratio == pytest.approx(100.0, rel=1e-6) and steps == 4
    assert sens.proportionality(small, large, below=1e-5, until=2)[1] == 2
    with pytest.raises(ValueError, match="share controller and seed"):
        sens.proportionality(small, sens.PerturbedPair("pid", 0, zero, ref, ref))


def test_variance_share_and_its_interval():
    same = sens.variance_share([1.0, 2.0, 4.0], [1.0, 2.0, 4.0])
    assert same["share"] == 0.0 and same["pair_std"] == 0.0 and same["max_change"] == 0.0
    swapped = sens.variance_share([0.0, 1.0], [1.0, 0.0])  # var(e) = 1/2, var over seeds = 1/2
    assert swapped["share"] == pytest.approx(1.0) and swapped["max_change"] == 1.0
    rng = np.random.default_rng(0)
    a = rng.normal(size=40)
    b = a + 0.1 * rng.normal(size=40)
    lo, hi = sens.share_interval(a, b, np.random.default_rng(1))
    assert 0.0 <= lo <= sens.variance_share(a, b)["share"] <= hi < 0.1
    assert sens.share_interval(a, b, np.random.default_rng(1)) == (lo, hi)  # same seed, same numbers
    with pytest.raises(ValueError, match="Generator"):
        sens.share_interval(a, b, 0)
    with pytest.raises(ValueError, match=">= 2 seeds"):
        sens.variance_share([1.0], [1.0])


# --- the allocation's decisions -------------------------------------------------------------------------
@pytest.mark.parametrize("which", ["unit", "identified"])
def test_allocation_decision_is_the_allocation(robot, which):
    scaling = None if which == "unit" else controller_scaling()
    for v in random_targets(robot, 8, 5, scaling=scaling):
        d = sens.allocation_decision(v, robot, scaling)
        al = allocate(v, robot, scaling=scaling)
        assert tuple(d.command) == (al.gamma_AR, al.gamma_AL, al.zeta_f)  # bitwise
        assert d.cost == al.cost and d.j_min <= d.cost <= d.band
        assert np.all(np.diff(d.basin_costs) >= 0)
        assert d.basin_costs[0] == pytest.approx(d.j_min, rel=1e-12, abs=1e-12)
        assert d.basins_in_band >= 1 and d.winner in ("minimiser", "candidate", "profile")
    off = sens.allocation_decision(v, robot, scaling, tie_break=False)
    assert math.isnan(off.band) and not off.tie_moved and off.cost == off.j_min


def test_an_exact_tie_and_the_least_amplitude(robot):
    """A pure surge target that a symmetric beat produces exactly: two basins reach J = 0 (an exact
    tie, gap 0), and the tie-break returns the least amplitude, at the zeta bound of most thrust."""
    ctx = problem_context(robot, None, robot.gamma0, robot.period)
    for zeta, bound in ((2.0, "max"), (0.5, "min")):
        v = ctx.inputs(0.4, 0.4, zeta)[0]
        d = sens.allocation_decision(v, robot)
        assert d.j_min == pytest.approx(0.0, abs=1e-20) and d.gap == 0.0 and d.basins_in_band >= 2
        assert d.zeta_bound == bound and d.command[0] == pytest.approx(d.command[1])
        assert d.command[0] < 0.4


def test_near_tie_census_counts():
    def decision(gap, in_band, bound="", moved=True):
        z = np.zeros(3)
        costs = np.array([1.0])
        return sens.AllocationDecision(z, z, 1.0, 1.0, 1.02, (0, 0, 0), costs, gap, in_band, "minimiser",
                                       bound, moved)  # fmt: skip

    decisions = [decision(0.0, 2), decision(5e-3, 2, "min"), decision(0.05, 1, "max"), decision(math.inf, 1,
                                                                                                  moved=False)]
    census = sens.near_tie_census(decisions, eps=(1e-3, 1e-2, 1e-1))
    assert census == {"steps": 4, "near_ties": {1e-3: 1, 1e-2: 2, 1e-1: 3}, "several_in_band": 2,
                      "tie_moved": 3, "zeta_min": 1, "zeta_max": 1}  # fmt: skip
    assert sens.decision_changes(decisions[0], decisions[1]) == ("zeta_bound",)
    assert sens.decision_changes(decisions[0], decisions[0]) == ()


def test_near_tie_census_on_allocation_targets(robot):
    """On a small set of targets: the census agrees with the decisions it counts."""
    decisions = [sens.allocation_decision(v, robot) for v in random_targets(robot, 12, 3)]
    census = sens.near_tie_census(decisions)
    assert census["steps"] == 12
    counts = list(census["near_ties"].values())
    assert counts == sorted(counts) and counts[-1] <= 12
    assert census["near_ties"][1e-3] == sum(d.gap < 1e-3 for d in decisions)
    assert census["several_in_band"] == sum(d.basins_in_band >= 2 for d in decisions)
    assert census["zeta_min"] + census["zeta_max"] == sum(d.zeta_bound != "" for d in decisions)


def test_allocation_path_tells_a_jump_from_a_continuous_change(robot):
    ctx = problem_context(robot, None, robot.gamma0, robot.period)
    surge = abs(ctx.inputs(0.4, 0.4, 2.0)[0][0])
    # backward to forward surge: zeta_f jumps from its lower to its upper bound where the thrust changes sign
    commands, ratio = sens.allocation_path([-surge, 0, 0], [surge, 0, 0], robot, n=8)
    assert ratio >= 0.5 and commands[0, 2] == robot.zeta_min and commands[-1, 2] == robot.zeta_max
    c0 = np.array([0.3, 0.2, 0.6])
    v0, v1 = ctx.inputs(*c0)[0], ctx.inputs(*(c0 + np.array([0.01, -0.01, 0.02])))[0]
    for tie_break in (True, False):
        _, ratio = sens.allocation_path(v0, v1, robot, n=8, tie_break=tie_break)
        assert 1 / 8 <= ratio < 0.25  # continuous: each of the 8 sub-steps carries about an eighth
    assert sens.allocation_path(v0, v0, robot, n=2)[1] == 0.0


def test_input_jacobian_and_the_valley(robot):
    jac = sens.input_jacobian([0.3, 0.2, 0.6], robot)
    assert jac.free == (True, True, True) and jac.condition > 1e3  # the valley of (39)
    np.testing.assert_allclose([np.linalg.norm(jac.soft), np.linalg.norm(jac.stiff)], 1.0)
    assert abs(jac.soft @ jac.stiff) < 1e-12
    assert np.linalg.norm(jac.matrix @ jac.soft) == pytest.approx(jac.singular_values[-1], rel=1e-9)
    at_bound = sens.input_jacobian([0.3, 0.2, robot.zeta_max], robot)
    assert at_bound.free == (True, True, False)
    assert np.all(at_bound.matrix[:, 2] == 0) and at_bound.soft[2] == 0
    with pytest.raises(ValueError, match="outside the bounds"):
        sens.input_jacobian([0.3, 0.2, 10.0], robot)
    with pytest.raises(ValueError, match="every variable"):
        sens.input_jacobian([0.0, 0.0, robot.zeta_max], robot)


def test_beat_response_along_the_valley(robot):
    """The averaged model barely responds along the valley (its soft direction), the plant does."""
    c = np.array([0.3, 0.2, 0.6])
    x = np.array([1.0, 0.5, 1.0, 0.0, 0.0, 0.0])
    jac = sens.input_jacobian(c, robot)
    h = 1e-4

    def response(direction, model):  # central differences (the valley is curved)
        return sens.beat_response(robot, x, c - h * direction, c + h * direction, model=model) / (2 * h)

    soft, stiff = response(jac.soft, "averaged"), response(jac.stiff, "averaged")
    assert soft < 1e-2 * stiff
    assert sens.beat_response(robot, x, c, c, model="averaged") == 0.0
    assert sens.beat_response(robot, x, c, c + 2 * h * jac.stiff, model="averaged") / h == pytest.approx(
        2 * sens.beat_response(robot, x, c, c + h * jac.stiff, model="averaged") / h, rel=1e-2)  # linear
    assert response(jac.soft, "plant") > 10 * soft
    ratio = sens.response_ratio(robot, x, c, c + 1e-9 * jac.soft)  # central differences, step 1e-4
    scale = float(np.max(np.abs(jac.soft)))  # the ratio scales the direction to a largest entry of 1
    ends = (c - h * jac.soft / scale, c + h * jac.soft / scale)
    expected = sens.beat_response(robot, x, *ends, model="plant") / sens.beat_response(robot, x, *ends,
                                                                                       model="averaged")
    assert ratio == pytest.approx(expected, rel=1e-2)  # (the direction as rounded in c + 1e-9 soft)
    with pytest.raises(ValueError, match="equal"):
        sens.response_ratio(robot, x, c, c)


# --- pairs of real trials ----------------------------------------------------------------------------------
def test_perturbed_pair_runs_the_named_trial(robot):
    pair = sens.perturbed_pair("backstepping", seed=1, duration=6.0)
    named = run_trial("backstepping", seed=1, duration=6.0)
    assert np.array_equal(pair.reference.commands, named.commands)  # bitwise: the same controller
    assert np.array_equal(pair.reference.state, named.state)
    np.testing.assert_array_equal(pair.perturbed.initial_state - pair.reference.initial_state, pair.delta)
    assert pair.delta[0] == pytest.approx(sens.DEFAULT_SHIFT, rel=1e-4) and np.all(pair.delta[1:] == 0)
    history = pair.histories[0]
    assert history["v"].shape == (history["t"].size, 3) and set(history["t"]) <= set(pair.reference.control_t)
    diff = sens.step_differences(pair)
    assert set(diff) == {"t", "position", "heading", "v", "u", "command", "allocation_gain"}
    assert np.all(diff["t"] == history["t"])
    assert 0.0 < diff["position"][0] < 1e3 * sens.DEFAULT_SHIFT  # the controller sees (about) the shift
    switches = sens.decision_switches(pair)
    assert switches.shape == pair.reference.control_t.shape and switches.dtype == bool
    again = sens.perturbed_pair("backstepping", seed=1, duration=6.0, delta=-1e-9, reference=pair)
    assert again.reference is pair.reference and again.histories[0] is pair.histories[0]
    assert again.delta[0] == pytest.approx(-1e-9, rel=1e-6)
    with pytest.raises(ValueError, match="other settings"):
        sens.perturbed_pair("backstepping", seed=2, duration=6.0, reference=pair)
    pid = sens.perturbed_pair("pid", seed=1, duration=3.0, delta=np.full(6, 1e-12))
    assert pid.histories is None and pid.scaling is None
    with pytest.raises(ValueError, match="backstepping pair"):
        sens.step_differences(pid)
    with pytest.raises(ValueError, match="pass delta"):
        sens.perturbed_pair("pid", seed=1, duration=3.0, initial_state=np.zeros(6))
    with pytest.raises(ValueError, match="allocation_options"):
        sens.perturbed_pair("pid", seed=1, duration=3.0, allocation_options={"tie_break": False})
    with pytest.raises(ValueError, match="delta"):
        sens.perturbed_pair("pid", seed=1, duration=3.0, delta=[1.0, 2.0])


def test_growth_decomposition_telescopes():
    pair = sens.perturbed_pair("backstepping", seed=1, duration=12.0)
    dec = sens.growth_decomposition(pair)
    size = sens.beat_divergence(*pair.trials)
    assert dec.steps == size.size  # 1e-3 m is not reached in 12 s
    total = dec.decades("continuous") + dec.decades("jump")
    assert total == pytest.approx(math.log10(size[-1] / pair.delta[0]), abs=1e-9)
    assert dec.count("continuous") + dec.count("jump") == dec.steps
    row, _ = sens.growth_row(pair)
    assert row["steps"] == dec.steps and row["first_divergence"] == sens.first_divergence(*pair.trials)
    first = sens.first_divergence_row(pair)
    assert first["step"] == row["first_divergence"]
    assert set(first["changed"]) <= set(sens.DECISIONS)


def test_sensitivity_figures():
    import matplotlib.pyplot as plt

    from fishlab.viz.sensitivity import plot_divergence, plot_step_growth

    base = np.tile([0.3, 0.2, 2.0], (4, 1))
    ref = _trial(base, lambda t: 0.5 + 0.0 * t)
    grown = _trial(base, lambda t: 0.5 + 1e-12 * np.exp(3 * t))
    zero = np.zeros(6)
    pairs = [sens.PerturbedPair(c, s, zero, ref, grown) for c in ("backstepping", "pid") for s in (0, 1)]
    fig = plot_divergence(pairs, {"walls off": pairs[0], "PID": pairs[2]}, 1e-9, 1e-4)
    left, right = fig.axes
    assert len(left.lines) == 4 + 2 and len(right.lines) == 2 + 2  # the curves and the two levels
    assert [t.get_text() for t in left.get_legend().get_texts()] == ["backstepping", "pid"]
    with pytest.raises(ValueError, match="need"):
        plot_divergence([], {}, 1e-9, 1e-4)
    steps = {"t": np.arange(4.0), "position": np.array([1e-12, 1e-11, 0.0, 1e-3]), "v": np.ones(4),
             "command": np.full(4, 1e-9)}  # fmt: skip
    kinds = ("continuous", "jump", "continuous")
    dec = sens.GrowthDecomposition(3, kinds, np.zeros(3), np.full(3, np.nan), 1.0)
    fig = plot_step_growth(steps, dec, first_divergence=1)
    assert len(fig.axes[0].lines) == 3 + 1 + 1  # three differences, one jump, the first divergence
    plt.close("all")
