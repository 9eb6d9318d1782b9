"""Smoke tests of the notebook figures moved into fishlab.viz (pid, yaw, scaling): they draw what
they are given and reject what they cannot draw."""

import math

import matplotlib
import matplotlib.pyplot as plt
import numpy as np
import pytest

from fishlab.control import PID, PIDGains
from fishlab.control.pid_analysis import (
    describing_function_damping,
    heading_loop,
    limit_cycle,
    linearize,
    straight_line_run,
    swimming_point,
)
from fishlab.experiment import yaw
from fishlab.model import BeatPair
from fishlab.scaling import COMPONENTS, TrajectoryComparison, default_scaling
from fishlab.viz import pid as vpid
from fishlab.viz import scaling as vscaling
from fishlab.viz import yaw as vyaw


@pytest.fixture(autouse=True)
def _close():
    yield
    plt.close("all")


def test_pid_figures(robot):
    pt = swimming_point(robot, math.radians(20))
    A, B = linearize(robot, pt)
    g = PIDGains.paper()
    L2 = heading_loop(A, B, g)
    fig = vpid.plot_loop_responses({"heading": (L2, "pid")}, 1.0, n=20)
    assert len(fig.axes[0].lines) == 2  # the response and the unit line
    damped = heading_loop(A, B, g, 1.0, describing_function_damping(robot, 0.2))
    loops = [(L2, "d = 0", "pid"), (damped, "d", "averaged")]
    fig, radii = vpid.plot_step_responses({"h": ("psi", loops)}, 10.0)
    assert radii[0][0] > 1.0 > radii[0][1]  # unstable without yaw damping, stable with it
    cycle = limit_cycle(robot, PID(robot), pt, A, B, g, steps=25, settle=5.0)
    assert len(vpid.plot_limit_cycle(cycle).axes[0].lines) == 3
    run = straight_line_run(PID(robot), robot, -0.005, math.pi, [1.05, 0.62, math.pi + 0.1, 0, 0, 0], 5)
    fig = vpid.plot_straight_runs({"a": run, "b": run})
    assert len(fig.axes[3].lines) == 2
    with pytest.raises(ValueError, match="one to three"):
        vpid.plot_straight_runs({})


def test_yaw_figures(robot):
    pair = BeatPair.single(robot, math.radians(30), 3.0)
    beat = yaw.within_beat_yaw(robot, pair)
    fig = vyaw.plot_within_beat_yaw({"Table I": beat}, 0.1)
    assert len(fig.axes[0].lines) == 3
    with pytest.raises(ValueError, match="no beat"):
        vyaw.plot_within_beat_yaw({}, 0.1)
    sweep = yaw.YawSweep(np.array([1.0, 2.0, 5.43, 10.0]), np.array([1e-3, 2e-3, 5e-3, 1e-2]),
                         np.array([0.01, 0.02, 0.03, 0.04]), np.array([0.1, 0.2, 0.5, 0.8]))  # fmt: skip
    ax = vyaw.plot_yaw_ratio_sweep(sweep, 5.43, "x").axes[0]
    assert len(ax.lines) == 3
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert "1: the averaged model's turn rate" in labels and "x" in labels  # every line is in the legend
    assert ax.get_xscale() == "log"
    assert [t.get_text() for t in ax.get_xticklabels()] == ["1", "2", "10"]  # whole multipliers, plain


def test_scaling_figures(robot):
    scaling = default_scaling()
    gA = robot.amplitude_max
    points = {"gammaA": np.array([gA, gA]), "zeta": np.array([0.5, 2.0]),
              "symmetric": np.array([False, True]), "K": np.ones((2, 3)),
              "weak": np.zeros((2, 3), dtype=bool)}  # fmt: skip
    fig = vscaling.plot_point_values(scaling, points, [gA], robot.zeta_min, robot.zeta_max)
    assert [ax.get_title() for ax in fig.axes] == list(COMPONENTS)
    t = np.arange(3.0)
    states = np.zeros((3, 6))
    cmp = TrajectoryComparison(t, states, states + 0.01, states, np.full(3, 0.01), np.zeros(3))
    pair = BeatPair.single(robot, 0.3, 2.0)
    assert len(vscaling.plot_validation_paths([cmp] * 4, [pair] * 4, (0, 1, 2, 3)).axes) == 4
    assert len(vscaling.plot_validation_errors([cmp, cmp], 60.0).axes[0].patches) == 4
    fig = vscaling.plot_bias_sensitivity({45.0: scaling}, math.radians(20), robot.zeta_min, robot.zeta_max)
    assert all(len(ax.lines) == 1 for ax in fig.axes)


def test_figure1_has_the_papers_three_panels(robot):
    from fishlab.viz.drawings import figure1

    _, axes = figure1(robot, math.radians(60), math.radians(30), math.radians(50))
    assert [ax.get_title()[:3] for ax in axes] == ["(a)", "(b)", "(c)"]
    assert "side view" in axes[1].get_title()
    texts = " ".join(t.get_text() for t in axes[1].texts)
    assert f"{100 * robot.fin_span:.1f} cm" in texts and f"{100 * robot.fin_chord:.1f} cm" in texts


def test_the_dual_loop_diagram_shows_the_beat_averaged_feedback():
    from fishlab.viz import diagram

    assert "beat_average" in diagram.ADDED_BLOCKS and "beat_average" in diagram.BLOCKS
    _, ax = diagram.draw_dual_loop()
    texts = [t.get_text() for t in ax.texts]
    assert any("once per fin beat" in t and "averaged over" in t for t in texts)
    assert any("at each beat start" in t for t in texts)
    assert any("not in the paper's Fig. 2" in t for t in texts)


def _map_results(extra: bool = False):
    """Claims-map results on the standard grid's facets, statuses alternating (synthetic values)."""
    import itertools
    from types import SimpleNamespace

    from fishlab.experiment import claims_map as cm
    from fishlab.experiment.claims import claim_holds

    out = []
    cells = itertools.product(("C_M", "c4"), ("paper", "fast"), ("full", "reduced"), (1.0, 2.5), (30.0, 45.0))
    for n, (h, d, b, m, g) in enumerate(cells):
        values = {k: (1.5 if (n + i) % 2 else 0.4, 1.0) for i, k in enumerate(cm.CLAIM_LETTERS)}
        values["steady_state"] = (3.0 + n % 7, 40.0)
        holds = {k: claim_holds(k, *v, 1.0) for k, v in values.items()}
        result = cm.CellResult(cm.Cell(m, h, g, d, b), 3, seeds=(0, 1, 2), values=values, holds=holds)
        if extra:  # a result carrying a field the figure does not know (e.g. a per-cell seed count)
            result = SimpleNamespace(**vars(result), seeds_deciding={"a": 3}, status=result.status)
        out.append(result)
    return out


def test_the_claims_map_is_two_rows_of_four_panels_with_a_second_encoding():
    from fishlab.viz.claims_map import STATUS_COLORS, STATUS_HATCHES, claim_unit, claims_map_figure

    fig, axes = claims_map_figure(_map_results())
    assert axes.shape == (2, 4)
    width, _ = fig.get_size_inches()
    assert width < 12.0  # readable at a page's width: the cells' numbers are 8 pt of a < 12 in figure
    ax = axes[0, 0]
    def colour(patch):
        return matplotlib.colors.to_hex(patch.get_facecolor())

    not_reproduced = [p for p in ax.patches if p.get_hatch() == STATUS_HATCHES["NOT reproduced"]]
    reproduced = [p for p in ax.patches if p.get_hatch() is None and p.get_fill()
                  and colour(p) == STATUS_COLORS["reproduced"].lower()]  # fmt: skip
    assert not_reproduced and reproduced
    assert all(colour(p) == STATUS_COLORS["NOT reproduced"].lower() for p in not_reproduced)
    units = [t.get_text() for t in ax.texts if "\n" in t.get_text()]
    keys = ("position_score", "orientation_score", "steady_state", "effort", "heading_steps")
    assert len(units) == 5 and all(u.endswith(claim_unit(k)) for u, k in zip(units, keys, strict=True))
    assert "deg" in claim_unit("steady_state") and "ratio" in claim_unit("effort")
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    assert labels[:2] == ["reproduced", "NOT reproduced"] and "Table I robot" in labels
    # tolerant of results with fields it does not use
    fig, axes = claims_map_figure(_map_results(extra=True))
    assert axes.shape == (2, 4)


def test_tank_panels_fill_their_figure(robot):
    from fishlab.experiment.simulation import run_trial
    from fishlab.viz.style import FIGSIZE

    trial = run_trial("pid", seed=0, duration=4.0)
    fig, axes = vyaw.plot_comparison_trials({"a": trial, "b": trial, "c": trial})
    assert tuple(fig.get_size_inches()) == FIGSIZE["double_short"] and len(fig.legends) == 1
    fig.canvas.draw()
    top = max(ax.get_position().y1 for ax in axes)
    bottom = min(ax.get_position().y0 for ax in axes)
    assert top - bottom > 0.45  # the three tanks take most of the height: no empty band
