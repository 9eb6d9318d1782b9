"""The claims map (fishlab.experiment.claims_map): cells, specs, statuses from sweep rows."""

import math

import numpy as np
import pytest

from fishlab.control.backstepping import BacksteppingGains
from fishlab.experiment import claims as results
from fishlab.experiment import claims_map as cm
from fishlab.experiment.simulation import compare
from fishlab.params import RobotParams
from fishlab.viz import tables
from fishlab.viz.claims_map import claims_map_figure


def test_cells_build_the_robots_of_both_hypotheses():
    robot = RobotParams.paper()
    assert cm.Cell(1.0, "C_M", 45.0).robot_overrides() == {}
    assert cm.Cell(1.0, "c4", 45.0).robot_overrides() == {}  # m = 1: both hypotheses are Table I
    for m in (2.5, 20.0):
        cmf = robot.with_overrides(cm.Cell(m, "C_M", 45.0).robot_overrides())
        c4f = robot.with_overrides(cm.Cell(m, "c4", 45.0).robot_overrides())
        assert cmf.J3 == pytest.approx(m * robot.J3, rel=1e-12) and c4f.J3 == pytest.approx(m * robot.J3)
        assert cmf.moment_coef == robot.moment_coef and cmf.c4 == pytest.approx(robot.c4 / m)
        assert c4f.c4 == pytest.approx(robot.c4, rel=1e-12)
    k = cm.variant_multiplier()
    assert 5.3 < k < 5.5
    variant = robot.with_overrides(cm.Cell(k, "C_M", 45.0).robot_overrides())
    assert variant.added_inertia == robot.with_slender_body_yaw_inertia().added_inertia  # exactly
    assert cm.Cell(k, "C_M", 45.0).is_variant and not cm.Cell(k, "c4", 45.0).is_variant
    assert cm.Cell(1.0, "c4", 45.0).is_table_i and not cm.Cell(1.0, "C_M", 30.0).is_table_i


def test_cell_specs_share_the_pid_trials():
    paper, fast = cm.Cell(2.5, "C_M", 30.0, "paper", "reduced"), cm.Cell(2.5, "C_M", 30.0, "fast", "reduced")
    bs_p, pid_p = paper.specs((0, 1), 240.0)
    bs_f, pid_f = fast.specs((0, 1), 240.0)
    assert pid_p == pid_f and bs_p != bs_f  # the decay is a backstepping gain only
    assert [s.seed for s in bs_p] == [0, 1] and all(s.controller == "pid" for s in pid_p)
    assert all(dict(s.loop) == {"blade": "reduced"} and s.gamma0_deg == 30.0 for s in bs_p + pid_p)
    assert all(s.scaling == "unit" for s in bs_p + pid_p)
    gains = dict(bs_f[0].gains)
    paper_gains = BacksteppingGains.paper()
    assert gains == {n: 10 * getattr(paper_gains, n) for n in ("zeta1", "zeta2", "zeta3", "zeta4")}
    assert dict(bs_p[0].gains) == {}
    table_i = cm.Cell(1.0, "C_M", 45.0).specs((0,), None)[0][0]
    assert table_i.gamma0_deg is None and dict(table_i.robot) == {} and dict(table_i.loop) == {}
    with pytest.raises(ValueError, match="identified only"):
        cm.Cell(2.5, "C_M", 45.0, scaling="identified")
    with pytest.raises(ValueError, match="blade"):
        cm.Cell(1.0, "C_M", 45.0, blade="half")


def test_grids():
    std = cm.MapGrid.standard()
    cells = std.cells()
    assert len([c for c in cells if c.scaling == "unit"]) == 5 * 2 * 3 * 2 * 2
    assert [c.scaling for c in cells if c.scaling != "unit"] == ["identified", "slender_body_yaw"]
    # m = 1 under both hypotheses is one robot; PID trials do not depend on the decay or the scaling
    robots = 9 * 3 * 2  # (1 + 4 multipliers x 2 hypotheses) x gamma_0 x blade
    assert len(std.specs()) == 5 * (robots * 2 + robots + 2)
    assert "122 cells, 820 distinct trials" in std.describe()
    assert "242 cells, 3320 distinct trials" in cm.MapGrid.extended().describe()
    assert cm.MapGrid().multipliers == (1.0,)
    tiny = cm.MapGrid.tiny(20.0)
    assert len(tiny.cells()) == 4 and len(tiny.specs()) == 6
    with pytest.raises(ValueError, match="repeats"):
        cm.MapGrid(multipliers=(1.0, 1.0))


@pytest.fixture(scope="module")
def tiny_map(tmp_path_factory):
    grid = cm.MapGrid.tiny(20.0)
    return cm.run_map(grid, scheduler="serial", cache=tmp_path_factory.mktemp("claims_map"), progress=False)


def test_statuses_follow_the_claims_rules(tiny_map):
    t_s = 1.0
    assert tiny_map.executed == 6 and tiny_map.cached == 0
    for res in tiny_map.results:
        assert not res.errors and res.trials == 1
        bs_specs, pid_specs = res.cell.specs(tiny_map.grid.seeds, tiny_map.grid.duration)
        bs = [tiny_map.rows[s] for s in bs_specs]
        pid = [tiny_map.rows[s] for s in pid_specs]
        assert res.values["position_score"] == (np.mean([r["position_error_m"] for r in bs]),
                                                np.mean([r["position_error_m"] for r in pid]))
        for key, (b, p) in res.values.items():
            assert res.holds[key] == results.claim_holds(key, b, p, t_s)
            assert res.status(key) == ("reproduced" if res.holds[key] else "NOT reproduced")
        assert math.isnan(res.values["heading_steps"][0])  # 20 s trials: claim (f) cannot be judged
        assert not res.holds["heading_steps"]


def test_the_map_equals_the_experiment_route(tiny_map):
    """The identified-K Table I cell gives the claims of notebook 06's route (compare + claims)."""
    exp = compare(trials=1, seed=0, duration=20.0, progress=False)
    claims = results.paper_claims(exp)
    ref = tiny_map.result(cm.Cell(1.0, "C_M", 45.0, scaling="identified"))
    for key, claim in claims.items():
        if key == "solve_time":  # wall-clock
            continue
        bs, pid = ref.values[key]
        if math.isnan(claim.backstepping):
            assert math.isnan(bs) and math.isnan(pid)
        else:
            assert (bs, pid) == (claim.backstepping, claim.pid)
        assert ref.holds[key] == claim.holds


def test_rerun_is_served_from_the_cache(tiny_map):
    again = cm.run_map(tiny_map.grid, scheduler="serial", cache=tiny_map.cache_dir, progress=False)
    assert again.executed == 0 and again.cached == 6
    for r1, r2 in zip(again.results, tiny_map.results, strict=True):  # the same rows, bit for bit
        assert r1.holds == r2.holds
        np.testing.assert_array_equal(np.array(list(r1.values.values())), np.array(list(r2.values.values())))


def test_summary_table_and_figure(tiny_map):
    summary = cm.summary_rows(tiny_map)
    assert [r["claim"] for r in summary] == ["a", "b", "c", "d", "e", "f"]
    for row in summary:
        assert row["cells"] == 2 and row["errors"] == 0
        hits = [r for r in tiny_map.map_results if r.holds[row["key"]]]
        assert row["reproduced"] == len(hits)
        assert row["table_i"] == tiny_map.result(cm.Cell(1.0, "C_M", 45.0)).status(row["key"])
        assert set(row["references"]) == {"Table I, identified K", "variant, its identified K"}
        assert tiny_map.share(row["key"]) == (row["reproduced"], row["cells"])
    big = tiny_map.select(j3_multiplier=lambda m: m > 2)
    assert [r.cell.j3_multiplier for r in big] == [cm.variant_multiplier()]
    assert tiny_map.select(blade="reduced") == []
    with pytest.raises(ValueError, match="unknown"):
        tiny_map.select(colour="red")
    text = tables.claims_map_markdown(summary, tiny_map.results, "notes")
    said = tables.claims_map_conclusions_markdown(tiny_map)
    for r in summary:  # the conclusions' counts are the cells' statuses, with the seeds that decide them
        assert f"reproduced in {r['reproduced']} of {r['cells']} cells" in said and r["seeds"] == 1
    assert "decided by 1 seed(s) per controller" in said
    assert all(res.seeds == tiny_map.grid.seeds for res in tiny_map.results)
    assert "| 0 |" in text  # the per-cell table lists each cell's seeds
    assert "## Beyond the paper: the claims map" in text and text.count("J3 x") >= 4
    fig, axes = claims_map_figure(tiny_map.results)
    assert axes.shape == (1, 1)  # one facet: one panel, its five claims as blocks of rows
    import matplotlib.pyplot as plt

    plt.close(fig)


def test_claim_values_from_rows_is_claim_values():
    """The one aggregation: an Experiment's claim values are those of its trials' rows, and the
    heading-step value is the mean curve's average over t >= 150 s."""
    exp = compare(("backstepping", "pid"), trials=2, duration=152.0, progress=False, scaling="unit")
    values = results.claim_values(exp)
    rows = {n: [results.claim_row(tr) for tr in exp.trials[n]] for n in ("backstepping", "pid")}
    assert values == results.claim_values_from_rows(rows["backstepping"], rows["pid"])
    for i, name in enumerate(("backstepping", "pid")):
        t, e = exp.mean_curve(name, "orientation")
        assert values["heading_steps"][i] == pytest.approx(math.degrees(e[t >= 150.0].mean()), rel=1e-12)
    with pytest.raises(ValueError, match="at least one"):
        results.claim_values_from_rows([], rows["pid"])


def test_robustness_rows_carry_the_spread_over_seeds(tmp_path):
    from fishlab.experiment import robustness
    from fishlab.viz import figures

    cases = robustness.robustness_cases()
    assert [c.study for c in cases] == ["mismatch"] * 6 + ["bias"] * 3 + ["reference"] * 3
    assert cases[0].case == "C_D -20 %" and "$C_D$" in cases[0].label and r"$\gamma_0$" in cases[6].label
    picked = [cases[0], cases[6]]  # C_D -20 %, gamma_0 = 30 deg with K = 1
    rows = robustness.run_robustness(picked, seeds=(0, 1), duration=8.0, scheduler="serial", cache=tmp_path,
                                     progress=False)  # fmt: skip
    expected = [(c.case, n) for c in picked for n in ("backstepping", "pid")]
    assert [(r["case"], r["controller"]) for r in rows] == expected
    metrics = [s.run().metrics() for s in picked[0].specs((0, 1), 8.0) if s.controller == "pid"]
    pid = rows[1]
    values = [m["orientation_error_deg"] for m in metrics]
    assert pid["trials"] == 2 and pid["duration"] == 8.0
    assert pid["orientation_error_deg"] == pytest.approx(np.mean(values), rel=1e-12)
    assert pid["orientation_error_deg_std"] == pytest.approx(np.std(values, ddof=1), rel=1e-12)
    one = robustness.run_robustness(picked[:1], seeds=(0,), duration=8.0, scheduler="serial", cache=tmp_path,
                                    progress=False)  # fmt: skip
    assert math.isnan(one[0]["position_error_m_std"])  # one seed: no spread
    import matplotlib.pyplot as plt

    fig, ax = figures.robustness_figure(rows, "orientation_error_deg")
    from matplotlib.container import ErrorbarContainer

    assert len(ax.patches) == 4 and sum(isinstance(c, ErrorbarContainer) for c in ax.containers) == 2
    assert "±1 std over the seeds" in fig.legends[0].get_title().get_text()
    assert any("gamma" in t.get_text() for t in ax.get_xticklabels())
    plt.close(fig)
