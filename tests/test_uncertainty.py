"""Claims decided with their uncertainty (fishlab.experiment.uncertainty, fishlab.experiment.claims_study):
the [claims] settings, the bootstrap intervals and statuses, the paper's 5-trial blocks, the
allocation-settings override that carries the tie-break band, and the study on short trials."""

import itertools
import math
from dataclasses import replace

import numpy as np
import pytest

from fishlab.control.allocation import AllocationSettings, allocate
from fishlab.experiment import ablation as ab
from fishlab.experiment import claims as results
from fishlab.experiment import claims_study as cs
from fishlab.experiment import simulation as sim
from fishlab.experiment import uncertainty as u
from fishlab.experiment.sweep import TrialSpec, loop_overrides
from fishlab.params import ParameterError, RobotParams, data_path
from fishlab.settings import ClaimsSettings, ExperimentConfig, LoopOptions
from fishlab.viz import tables
from fishlab.viz.uncertainty import claims_interval_figure, tie_break_figure

SETTINGS = ClaimsSettings.default()


# --- the settings ------------------------------------------------------------------------------------
def test_claims_settings_rule():
    s = SETTINGS
    a, b = s.seeds("A"), s.seeds("B")
    assert len(a) == len(b) == s.trials >= 20
    assert not set(a) & set(b) and min(a + b) >= s.development_seeds >= 5  # never seeds 0-4
    assert s.seeds("A", fast=True) == a[: s.trials_fast] and 2 <= s.trials_fast <= s.trials
    assert a == tuple(range(s.block_a_seed, s.block_a_seed + s.trials))
    assert ExperimentConfig.default().claims == s
    with pytest.raises(ValueError, match="block must be"):
        s.seeds("C")


@pytest.mark.parametrize(("old", "new", "match"), [
    ("trials = 20.0 ", "trials = 19.0 ", r"\[claims\] trials = 19.0 must be >= 20"),
    ("trials_fast = 3.0 ", "trials_fast = 30.0 ", r"trials_fast = 30 must be <= \[claims\] trials"),
    ("block_a_first_seed = 1000.0", "block_a_first_seed = 3.0",
     r"block_a_first_seed = 3 must be >= \[claims\] development_seeds = 10"),
    ("block_b_first_seed = 2000.0", "block_b_first_seed = 1019.0", r"first_seed = 1019 must keep block B"),
    ("block_b_first_seed = 2000.0", "block_b_first_seed = 990.0", r"first_seed = 990 must keep block B"),
    ("confidence = 0.95 ", "confidence = 1.0 ", r"\[claims\] confidence = 1.0 must be > 0.5 and < 1"),
    ("resamples = 9999.0 ", "resamples = 99.0 ", r"\[claims\] resamples = 99.0 must be >= 999"),
    ("bootstrap_seed = 20240.0 ", "bootstrap_seed = 1.5 ", r"bootstrap_seed = 1.5 .*whole number"),
    ("bootstrap_seed = 20240.0 ", 'bootstrap_seed = "x" ', r"\[claims\] bootstrap_seed = 'x' has type str"),
])  # fmt: skip
def test_claims_file_errors_name_file_key_and_bound(tmp_path, old, new, match):
    text = data_path("experiment.toml").read_text()
    assert old in text
    bad = tmp_path / "experiment.toml"
    bad.write_text(text.replace(old, new, 1))
    with pytest.raises(ParameterError, match=r"experiment.toml: .*" + match):
        ExperimentConfig.from_toml(bad)


def test_claims_section_is_required(tmp_path):
    text = data_path("experiment.toml").read_text()
    bad = tmp_path / "experiment.toml"
    bad.write_text(text.replace("resamples = 9999.0", ""))
    with pytest.raises(ParameterError, match=r"\[claims\].*resamples"):
        ExperimentConfig.from_toml(bad)


# --- intervals and statuses ------------------------------------------------------------------------------
def test_status_of_interval():
    assert u.status_of_interval(-2.0, -1.0) == u.REPRODUCED
    assert u.status_of_interval(-2.0, 0.5) == u.INCONCLUSIVE
    assert u.status_of_interval(0.1, 0.5) == u.NOT_REPRODUCED
    assert u.status_of_interval(-1.0, 0.0, strict=True) == u.INCONCLUSIVE  # "< 0" not shown
    assert u.status_of_interval(-1.0, 0.0, strict=False) == u.REPRODUCED  # "<= 0" shown
    assert u.status_of_interval(0.0, 1.0, strict=True) == u.NOT_REPRODUCED
    assert u.status_of_interval(0.0, 1.0, strict=False) == u.INCONCLUSIVE
    assert u.status_of_interval(math.nan, 1.0) == u.NOT_REPRODUCED
    with pytest.raises(ValueError, match="low"):
        u.status_of_interval(1.0, 0.0)


def test_combine_statuses_is_the_three_valued_and():
    R, I, N = u.REPRODUCED, u.INCONCLUSIVE, u.NOT_REPRODUCED
    table = {(R, R): R, (R, I): I, (I, I): I, (R, N): N, (I, N): N, (N, N): N}
    for (a, b), want in table.items():
        assert u.combine_statuses([a, b]) == u.combine_statuses([b, a]) == want
    with pytest.raises(ValueError):
        u.combine_statuses(["maybe"])


def test_bootstrap_interval_is_seeded_paired_and_covers_the_mean():
    rng = np.random.default_rng(5)
    common = rng.normal(0.0, 1.0, 20)  # a shared per-seed effect: pairing removes it
    bs, pid = common + rng.normal(-0.3, 0.1, 20), common + rng.normal(0.0, 0.1, 20)
    est, lo, hi = u.bootstrap_interval([bs, pid], [1.0, -1.0], SETTINGS)
    assert (est, lo, hi) == u.bootstrap_interval([bs, pid], [1.0, -1.0], SETTINGS)  # same seed, same bits
    assert math.isclose(est, np.mean(bs - pid), rel_tol=1e-12) and lo < est < hi < 0.0
    # the same numbers unpaired (PID's trials shuffled): the shared effect no longer cancels
    _, lo2, hi2 = u.bootstrap_interval([bs, pid[::-1]], [1.0, -1.0], SETTINGS)
    assert hi2 - lo2 > 3 * (hi - lo)
    # another bootstrap seed moves the interval a little, not the estimate
    other = replace(SETTINGS, bootstrap_seed=SETTINGS.bootstrap_seed + 1)
    e3, lo3, hi3 = u.bootstrap_interval([bs, pid], [1.0, -1.0], other)
    assert e3 == est and (lo3, hi3) != (lo, hi) and abs(lo3 - lo) < 0.2 * (hi - lo)
    # the one-sample form equals the paired form on the differences
    assert u.bootstrap_interval([bs - pid], [1.0], SETTINGS)[0] == pytest.approx(est, rel=1e-12)


def test_bootstrap_interval_edge_cases():
    assert u.bootstrap_interval([np.full(5, 2.0), np.ones(5)], [1.0, -1.0], SETTINGS) == (1.0, 1.0, 1.0)
    assert all(math.isnan(x) for x in u.bootstrap_interval([np.array([1.0, math.nan, 2.0])], [1.0], SETTINGS))
    with pytest.raises(ValueError, match="at least 2"):
        u.bootstrap_interval([np.ones(1)], [1.0], SETTINGS)
    with pytest.raises(ValueError, match="equal length"):
        u.bootstrap_interval([np.ones(3), np.ones(4)], [1.0, -1.0], SETTINGS)


def _rows(values: dict[str, list[float]], seeds) -> list[dict]:
    keys = results.CLAIM_ROW_KEYS
    return [{"seed": s, **{keys[k]: v[i] for k, v in values.items()}} for i, s in enumerate(seeds)]


def _block(rng, n=20, orientation_pid=60.0, steady=5.0, effort_gap=20.0):
    seeds = list(range(1000, 1000 + n))
    bs = {"position_score": rng.normal(0.07, 0.03, n), "orientation_score": rng.normal(15.0, 2.0, n),
          "steady_state": rng.normal(steady, 1.0, n), "effort": rng.normal(167.0 + effort_gap, 5.0, n),
          "solve_time": rng.uniform(1e-3, 3e-3, n), "heading_steps": rng.normal(10.0, 2.0, n)}
    pid = {"position_score": rng.normal(0.26, 0.1, n),
           "orientation_score": rng.normal(orientation_pid, 10.0, n),
           "steady_state": rng.normal(30.0, 5.0, n), "effort": np.full(n, 167.0),
           "solve_time": rng.uniform(1e-5, 2e-5, n), "heading_steps": rng.normal(40.0, 5.0, n)}
    return _rows(bs, seeds), _rows(pid, seeds)


def test_decide_claims_on_clear_cases():
    bs, pid = _block(np.random.default_rng(1))
    d = u.decide_claims(bs, pid, 1.0, SETTINGS)
    assert set(d) == set(results.CLAIM_ROW_KEYS)
    assert {k: x.status for k, x in d.items()} == {
        "position_score": u.REPRODUCED, "orientation_score": u.REPRODUCED, "steady_state": u.REPRODUCED,
        "effort": u.NOT_REPRODUCED, "solve_time": u.REPRODUCED, "heading_steps": u.REPRODUCED}  # fmt: skip
    o = d["orientation_score"].intervals[0]  # the contrast bs - 0.5 PID, in deg
    arr = u.claim_arrays(bs, pid)["orientation_score"]
    assert math.isclose(o.estimate, np.mean(arr[0] - results.SIGNIFICANT_RATIO * arr[1]), rel_tol=1e-12)
    ss = d["steady_state"]
    assert [iv.label for iv in ss.intervals] == ["backstepping - PID", "backstepping - 6.75 deg"]
    assert ss.seeds == tuple(range(1000, 1020)) and ss.n == 20
    assert ss.backstepping_sd == pytest.approx(np.std(u.claim_arrays(bs, pid)["steady_state"][0], ddof=1))
    assert "backstepping - PID" in d["effort"].interval_text()


def test_decide_claims_straddling_and_bounds():
    rng = np.random.default_rng(2)
    # orientation: backstepping about half of PID: the contrast straddles 0
    bs, pid = _block(rng, orientation_pid=30.0)
    assert u.decide_claims(bs, pid, 1.0, SETTINGS)["orientation_score"].status == u.INCONCLUSIVE
    # steady state: below PID but around the 6.75 deg bound; then clearly above it
    bs, pid = _block(rng, steady=6.75)
    d = u.decide_claims(bs, pid, 1.0, SETTINGS)["steady_state"]
    assert [iv.status for iv in d.intervals] == [u.REPRODUCED, u.INCONCLUSIVE] and d.status == u.INCONCLUSIVE
    bs, pid = _block(rng, steady=9.0)
    assert u.decide_claims(bs, pid, 1.0, SETTINGS)["steady_state"].status == u.NOT_REPRODUCED
    # effort: a gap of 0 +- noise
    bs, pid = _block(rng, effort_gap=0.0)
    assert u.decide_claims(bs, pid, 1.0, SETTINGS)["effort"].status == u.INCONCLUSIVE
    # the solve-time claim against t_s
    assert u.decide_claims(bs, pid, 1e-3, SETTINGS)["solve_time"].status == u.NOT_REPRODUCED


def test_trials_must_be_paired_by_seed():
    bs, pid = _block(np.random.default_rng(3), n=4)
    pid[1]["seed"] = 77
    with pytest.raises(ValueError, match="paired by seed"):
        u.decide_claims(bs, pid, 1.0, SETTINGS)
    with pytest.raises(ValueError, match="same number"):
        u.decide_claims(bs[:3], pid, 1.0, SETTINGS)
    bs, pid = _block(np.random.default_rng(3), n=4)
    bs[2]["error"] = "RuntimeError: boom"
    with pytest.raises(ValueError, match="boom"):
        u.decide_claims(bs, pid, 1.0, SETTINGS)


def test_block_probabilities_enumerate_every_block():
    bs, pid = _block(np.random.default_rng(4), n=8, steady=6.75)
    got = u.block_probabilities(bs, pid, 1.0, 5, SETTINGS)
    assert (got.size, got.n, got.blocks, got.method) == (5, 8, math.comb(8, 5), "exact enumeration")
    arr = u.claim_arrays(bs, pid)
    for key, (b, p) in arr.items():  # brute force: the point rule on every 5 of the 8 seeds
        hits = [results.claim_holds(key, float(np.mean(b[list(c)])), float(np.mean(p[list(c)])), 1.0)
                for c in itertools.combinations(range(8), 5)]
        assert got.reproduced(key) == pytest.approx(np.mean(hits), abs=1e-15)
        assert sum(got.probabilities[key].values()) == pytest.approx(1.0)
        assert got.probabilities[key][u.INCONCLUSIVE] == 0.0  # the point rule has two statuses
    assert 0.0 < got.reproduced("steady_state") < 1.0
    with pytest.raises(ValueError, match="size"):
        u.block_probabilities(bs, pid, 1.0, 9, SETTINGS)


def test_block_probabilities_monte_carlo_beyond_the_limit(monkeypatch):
    bs, pid = _block(np.random.default_rng(4), n=8, steady=6.75)
    exact = u.block_probabilities(bs, pid, 1.0, 5, SETTINGS)
    monkeypatch.setattr(u, "MAX_ENUMERATION", 10)
    monkeypatch.setattr(u, "MONTE_CARLO_DRAWS", 4000)
    mc = u.block_probabilities(bs, pid, 1.0, 5, SETTINGS)
    assert mc.method == f"Monte Carlo (seed {SETTINGS.bootstrap_seed})" and mc.blocks == 4000
    assert mc.probabilities == u.block_probabilities(bs, pid, 1.0, 5, SETTINGS).probabilities  # seeded
    assert mc.reproduced("steady_state") == pytest.approx(exact.reproduced("steady_state"), abs=0.05)


def test_block_agreement():
    bs, pid = _block(np.random.default_rng(6))
    a = u.decide_claims(bs, pid, 1.0, SETTINGS)
    bs2, pid2 = _block(np.random.default_rng(7), steady=9.0)
    b = u.decide_claims(bs2, pid2, 1.0, SETTINGS)
    agree = u.block_agreement(a, b)
    assert agree["steady_state"] is False and agree["position_score"] is True


# --- carrying the tie-break band ---------------------------------------------------------------------------
def test_allocation_settings_overrides():
    base = AllocationSettings.default()
    s = base.with_overrides({"tie_break.rel_tol": 0.05})
    assert s.tie_rel_tol == 0.05 and s.tie_abs_tol == base.tie_abs_tol and "rel_tol = 0.05" in s.source
    assert base.with_overrides({}) is base
    with pytest.raises(ParameterError, match=r"\[tie_break\] rel_tol = 0.5 must be in \[0, 0.1\]"):
        base.with_overrides({"tie_break.rel_tol": 0.5})
    with pytest.raises(ParameterError, match=r"unknown override 'tie_break\.band'"):
        base.with_overrides({"tie_break.band": 0.5})
    with pytest.raises(ParameterError, match=r"\[fast\] n_zeta = 2000 must be"):
        base.with_overrides({"fast.n_zeta": 2000})


def test_allocate_uses_the_settings_given():
    robot = RobotParams.paper()
    v = np.array([0.004, 0.0, 0.02])
    default = allocate(v, robot)
    same = allocate(v, robot, settings=AllocationSettings.default())
    assert (same.gamma_AR, same.gamma_AL, same.zeta_f, same.cost) == (default.gamma_AR, default.gamma_AL,
                                                                       default.zeta_f, default.cost)
    off = AllocationSettings.default().with_overrides({"tie_break.rel_tol": 0.0, "tie_break.abs_tol": 0.0})
    assert allocate(v, robot, settings=off).cost == pytest.approx(allocate(v, robot, tie_break=False).cost)
    wider = AllocationSettings.default().with_overrides({"tie_break.rel_tol": 0.1})
    wide = allocate(v, robot, settings=wider)
    assert wide.gamma_AR**2 + wide.gamma_AL**2 <= default.gamma_AR**2 + default.gamma_AL**2 + 1e-12
    with pytest.raises(ValueError, match="AllocationSettings"):
        allocate(v, robot, settings={"tie_break.rel_tol": 0.1})


def test_trial_spec_carries_the_band_and_the_servo_voltage():
    spec = TrialSpec("backstepping", 3, duration=5.0, allocation={"tie_break.rel_tol": 0.05},
                     servo_voltage=4.8)
    assert TrialSpec.from_toml(spec.to_toml()) == spec and TrialSpec.from_json(spec.to_json()) == spec
    kwargs = spec.trial_kwargs()
    assert kwargs["allocation"].tie_rel_tol == 0.05 and kwargs["servo"].supply_voltage == 4.8
    assert "allocation" not in TrialSpec("backstepping", 3).trial_kwargs()
    with pytest.raises(ParameterError, match="rel_tol"):
        TrialSpec("backstepping", 3, allocation={"tie_break.rel_tol": 0.2}).validate()
    with pytest.raises(ParameterError, match="supply_voltage"):
        TrialSpec("pid", 3, servo_voltage=7.4).validate()
    with pytest.raises(ValueError, match="servo_voltage"):
        TrialSpec("pid", 3, servo_voltage=-1.0)
    # the band reaches the trial: the narrower band picks other, larger amplitudes at some step
    tr = sim.run_trial("backstepping", seed=3, duration=5.0, allocation=kwargs["allocation"])
    wide = sim.run_trial("backstepping", seed=3, duration=5.0)  # the file's band, 1.1
    assert not np.array_equal(tr.commands, wide.commands)
    amp = lambda t: np.hypot(t.commands[:, 0], t.commands[:, 1])  # noqa: E731
    first = int(np.argmax(np.any(tr.commands != wide.commands, axis=1)))  # the first step they differ
    assert amp(tr)[first] >= amp(wide)[first] - 1e-12  # least amplitude within the wider band
    with pytest.raises(ValueError, match="allocation must be"):
        sim.run_trial("backstepping", seed=3, duration=2.0, allocation={"tie_break.rel_tol": 0.05})


def test_tie_break_overrides():
    file_band = AllocationSettings.default().tie_rel_tol
    assert cs.tie_break_overrides(file_band) == {}  # the file's band: the default trials
    assert cs.tie_break_overrides(None) == {"tie_break.rel_tol": 0.0, "tie_break.abs_tol": 0.0}
    assert cs.tie_break_overrides(0.05) == ({"tie_break.rel_tol": 0.05} if file_band != 0.05 else {})
    assert cs.band_label(None) == "no tie-break" and cs.band_label(0.05) == "band 1.05"
    assert None in cs.TIE_BREAK_BANDS and {0.001, 0.01, 0.05, 0.1} <= set(cs.TIE_BREAK_BANDS)
    with pytest.raises(ValueError, match="band"):
        cs.tie_break_overrides(-0.1)


def test_loop_overrides():
    assert loop_overrides(LoopOptions.default()) == {}
    earlier = LoopOptions.paper_literal()
    got = loop_overrides(earlier)
    assert TrialSpec("pid", 0, loop=got).trial_kwargs()["loop"] == earlier


# --- the study on short trials -----------------------------------------------------------------------------
@pytest.fixture(scope="module")
def study(tmp_path_factory):
    seeds = SETTINGS.seeds("A", fast=True)
    exp = sim.compare(trials=len(seeds), seed=seeds[0], duration=12.0, progress=False)
    cases = [c for c in ab.ablation_cases() if c.key in ("earlier", "default", "unit_scaling")]
    cache = tmp_path_factory.mktemp("claims")
    kwargs = {"bands": (None, 0.01, 0.1), "fast": True, "duration": 12.0, "scheduler": "serial",
              "cache": cache, "progress": False}
    return exp, cs.run_claims_study(exp, cases, **kwargs), cases, kwargs


def test_the_study_decides_every_group_by_one_rule(study):
    exp, st, _, _ = study
    n = SETTINGS.trials_fast
    assert st.seeds_a == SETTINGS.seeds("A", True) and st.seeds_b == SETTINGS.seeds("B", True)
    assert [r["seed"] for r in st.block_b["pid"]] == list(st.seeds_b)
    t_s = ExperimentConfig.default().control_period
    for block, decisions in ((st.block_a, st.decisions_a), (st.block_b, st.decisions_b)):
        again = u.decide_claims(block["backstepping"], block["pid"], t_s, SETTINGS)
        assert {k: (d.status, d.intervals) for k, d in again.items()} == \
            {k: (d.status, d.intervals) for k, d in decisions.items()}  # fmt: skip
    assert st.agreement == {k: st.decisions_a[k].status == st.decisions_b[k].status for k in st.decisions_a}
    assert st.probabilities_a.size == min(int(ExperimentConfig.default().trials), n)
    # block A's rows are the in-process experiment's trials
    assert [r["position_error_m"] for r in st.block_a["backstepping"]] == \
        [tr.metrics()["position_error_m"] for tr in exp.trials["backstepping"]]  # fmt: skip
    # the default ablation row and the file's band are block A
    assert st.ablation_row("default").rows == st.block_a
    file_band = next(b for b in st.bands if b.default)
    assert file_band.band == AllocationSettings.default().tie_rel_tol
    assert file_band.rows == st.block_a["backstepping"]
    assert all(b.pid_rows == st.block_a["pid"] for b in st.bands)
    off = next(b for b in st.bands if b.band is None)
    assert off.overrides == {"tie_break.rel_tol": 0.0, "tie_break.abs_tol": 0.0}
    assert all(r["allocation"] == off.overrides for r in off.rows)
    # the unit-scaling row's PID trials are the same trials as the earlier row's (not the same loop) ...
    unit = st.ablation_row("unit_scaling")
    assert all(r["scaling"] == "unit" for r in unit.rows["backstepping"] + unit.rows["pid"])
    # ... and equal block A's PID (the PID uses no model), bit for bit
    for a, b in zip(unit.rows["pid"], st.block_a["pid"], strict=True):
        assert all(a[k] == b[k] or (math.isnan(a[k]) and math.isnan(b[k]))  # NaN: a window the trial lacks
                   for k in ("position_error_m", "effort", "steady_state_orientation_error_deg"))
    assert set(st.design) == set(cs.DESIGN_SCALINGS)
    for label, d in st.design.items():
        assert all(r["plant"] == "averaged" and r["scaling"] == cs.DESIGN_SCALINGS[label]
                   for c in ("backstepping", "pid") for r in d["rows"][c])  # fmt: skip
    assert st.executed > 0 and st.cached == 0


def test_the_study_reports(study):
    exp, st, _, _ = study
    decisions = st.decisions_a
    design = st.design["averaged model as plant"]
    claims = results.paper_claims(exp, design=design["rows"], ablation=st.ablation, decisions=decisions,
                                  design_decisions=design["decisions"])
    for key, c in claims.items():
        assert c.status == decisions[key].status and c.decision is decisions[key]
        assert (c.reason == "") == (c.status == u.REPRODUCED)
    text = tables.uncertainty_claims_markdown(claims, st, "notes")
    assert text.count("\n| ") >= 7 and ("disagree" in text) == bool(st.disagreements)
    assert f"seeds {st.seeds_a[0]}-{st.seeds_a[-1]}" in text
    assert "no tie-break" in tables.tie_break_markdown(st.bands, "bands")
    assert "trials" in tables.block_summary_markdown({"A": st.block_a, "B": st.block_b})
    _, axes = claims_interval_figure({"A": st.decisions_a, "B": st.decisions_b})
    assert len(axes.flat) == 6
    _, ax = tie_break_figure(st.bands, u.STEADY_STATE_BOUND_DEG)
    assert len(ax.get_legend().get_texts()) == len(st.bands)


def test_a_second_run_is_served_from_the_cache(study):
    exp, st, cases, kwargs = study
    again = cs.run_claims_study(exp, cases, **kwargs)
    assert again.executed == 0 and again.cached == st.executed
    for key, d in st.decisions_b.items():
        assert again.decisions_b[key].intervals == d.intervals


def test_the_study_checks_block_a(study):
    exp, _, _, _ = study
    with pytest.raises(ValueError, match="block A"):
        cs.run_claims_study(exp, fast=False, duration=12.0, scheduler="serial", cache=False, progress=False)
    with pytest.raises(ValueError, match="s long"):
        cs.run_claims_study(exp, fast=True, scheduler="serial", cache=False, progress=False)
