"""Claims of section IV-B, result tables and the Fig. 4-8 helpers, on short test-controller runs."""

import math

import numpy as np
import pytest

from fishlab.control.common import FinCommand
from fishlab.experiment import claims as results
from fishlab.experiment.simulation import compare, run_trial
from fishlab.model import BeatPair, simulate_averaged
from fishlab.params import FinBeat, RobotParams
from fishlab.settings import LoopOptions
from fishlab.viz import figures, tables


class Const:
    def __init__(self, amplitude_deg, zeta=3.5):
        a = math.radians(amplitude_deg)
        self.command = FinCommand(a, a, zeta)

    def reset(self):
        pass

    def step(self, t, measured_state, reference):
        return self.command


@pytest.fixture(scope="module")
def experiment():
    return compare({"backstepping": Const(5.0), "pid": Const(30.0)}, trials=2, duration=6.0, progress=False)


def test_claims_are_evaluated_with_reasons(experiment):
    claims = results.paper_claims(experiment, design=experiment)
    assert list(claims) == ["position_score", "orientation_score", "steady_state", "effort", "solve_time",
                            "heading_steps"]  # fmt: skip
    s = experiment.summary()
    effort = claims["effort"]
    assert effort.backstepping == s["backstepping"]["effort"] < effort.pid == s["pid"]["effort"]
    assert effort.holds and effort.status == "reproduced" and effort.reason == ""
    assert claims["solve_time"].holds  # a constant command is far faster than t_s
    heading = claims["heading_steps"]  # 6 s trials never reach the t = 150 s heading step
    assert not heading.holds and "shorter than 150 s" in heading.reason
    for c in claims.values():
        assert c.holds or c.reason
        assert c.status in ("reproduced", "NOT reproduced")


def test_claim_criteria():
    assert results._holds("position_score", 0.1, 0.2, 1.0)
    assert not results._holds("position_score", 0.3, 0.2, 1.0)
    assert results._holds("orientation_score", 10.0, 20.0, 1.0)
    assert not results._holds("orientation_score", 11.0, 20.0, 1.0)  # not "significantly" better
    assert results._holds("steady_state", 4.0, 10.0, 1.0)
    assert results._holds("steady_state", 1.0, 10.0, 1.0)  # better than 4.5 deg also counts
    assert not results._holds("steady_state", 8.0, 10.0, 1.0)
    assert not results._holds("steady_state", 4.0, 3.0, 1.0)
    assert results._holds("solve_time", 0.35, 0.0, 1.0) and not results._holds("solve_time", 1.2, 0.0, 1.0)
    assert not results._holds("effort", float("nan"), 1.0, 1.0)


def test_tables(experiment):
    claims = results.paper_claims(experiment)
    text = tables.claims_markdown(claims, {"test": experiment}, notes="note")
    assert "| claim (paper) |" in text and "note" in text
    assert text.count("NOT reproduced") == sum(not c.holds for c in claims.values())
    pair = {"a": Const(10.0), "b": Const(20.0)}
    rows = results.run_cases({"short": {"duration": 3.0}}, trials=1, progress=False, controllers=pair)
    assert [r["controller"] for r in rows] == ["a", "b"]
    assert rows[0]["effort"] < rows[1]["effort"]
    md = tables.robustness_markdown(rows, "T")
    assert md.startswith("### T") and md.count("| short |") == 2


def test_trial_diagnostics():
    tr = run_trial(Const(40.0), duration=4.0, initial_state=[-0.5, 0.6, 0.0, 0, 0, 0],
                   loop=LoopOptions.paper_literal())  # no walls: the robot may start outside  # fmt: skip
    d = results.trial_diagnostics(tr)
    assert d["saturated"] == 0.75  # every step after the observer's warm-up (none at t = 0)
    assert d["outside_tank"] > 0.5  # starts half a metre outside the enclosed area
    assert d["max_position_error_m"] >= d["final_position_error_m"] > 0


def test_averaged_plant_model_is_the_averaged_model():
    r = RobotParams.paper()
    x0 = np.array([1.0, 0.6, 0.3, 0.0, 0.0, 0.0])
    c = Const(20.0)
    tr = run_trial(c, duration=5.0, initial_state=x0, measurement="exact", plant_model="averaged",
                   scaling="unit", loop=LoopOptions.paper_literal())  # fmt: skip
    still, neutral = FinBeat(r.gamma0, 0.0, 0.5, 1.0), FinBeat(r.gamma0, 0.0, 1.0, 1.0)
    # still to the first beat start, a neutral beat (no command in the observer's warm-up), then c
    beats = [BeatPair(still, still), BeatPair(neutral, neutral)] + [c.command.beats(r)] * 4
    traj = simulate_averaged(r, beats, x0)
    np.testing.assert_allclose(tr.state, traj.at(tr.t), atol=1e-12)
    with pytest.raises(ValueError, match="plant_model"):
        run_trial(c, duration=1.0, plant_model="cfd")


def test_figures_build(experiment):
    import matplotlib.pyplot as plt

    fig, axes = figures.fig4_trajectories({k: v[0] for k, v in experiment.trials.items()})
    assert len(axes) == 2 and len(axes[0].lines) >= 3
    makers = (figures.fig5_position_error, figures.fig6_angle_error, figures.fig7_scores, figures.fig8_effort)
    for make in makers:
        fig, _ = make(experiment)
        plt.close(fig)
    rows = [{"case": "x", "controller": "pid", "orientation_error_deg": 3.0}]
    fig, ax = figures.robustness_figure(rows, "orientation_error_deg")
    assert len(ax.patches) == 1
    plt.close("all")
    with pytest.raises(ValueError):
        figures.fig4_trajectories({})


def test_figures_explain_themselves(experiment):
    import matplotlib.pyplot as plt
    from matplotlib.collections import PolyCollection

    fig, axes = figures.fig4_trajectories({k: v[0] for k, v in experiment.trials.items()})
    assert axes[0].get_xlim() == axes[1].get_xlim() and axes[0].get_ylim() == axes[1].get_ylim()
    # one legend for both panels, outside the tank, naming every marker and line
    assert all(ax.get_legend() is None for ax in axes) and len(fig.legends) == 1
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    for want in ("tank wall (2.3 m x 1.2 m)", "reference start", "Backstepping start", "Backstepping end",
                 "PID start", "PID end", "desired heading (every 20 s)"):  # fmt: skip
        assert want in labels, (want, labels)
    assert any("wall margin" in lab for lab in labels) and len(labels) == len(set(labels))
    fig, ax = figures.fig6_angle_error(experiment)
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert "PID, range within each beat" in labels and "PID, mean over each 1 s beat" in labels
    bands = [c for c in ax.collections if isinstance(c, PolyCollection)]
    assert len(bands) == 2 and all(b.get_alpha() < 0.5 for b in bands)  # light bands under the lines
    assert "band: its range within the beat" in ax.get_title()
    fig, axes = figures.fig7_scores(experiment)
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    assert "error bar: std of the error over time, mean over the 2 trials" in labels
    assert "one trial's score" in labels and "time mean" in axes[0].get_ylabel()
    fig, ax = figures.fig8_effort(experiment)
    s = experiment.summary()
    assert "(rad s)" in ax.get_ylabel() and "2 trials per controller" in ax.get_title()
    texts = [t.get_text() for t in ax.texts]
    assert any(t.startswith(f"{s['backstepping']['effort']:.1f} ± ") and t.endswith(" rad s") for t in texts)
    lo, hi = sorted(s[n]["effort"] for n in ("backstepping", "pid"))
    assert lo - 0.5 * (hi - lo) < ax.get_ylim()[0] < lo  # the axis spans the data, not from zero
    assert not ax.patches  # dots and markers, no bars
    plt.close("all")


def test_beat_average_and_case_labels():
    t = np.arange(0.0, 3.0 + 1e-9, 0.1)
    centres, means = figures.beat_average(t, t, 1.0)
    np.testing.assert_allclose(centres, [0.5, 1.5, 2.5])
    np.testing.assert_allclose(means, [0.45, 1.45, 2.45])
    expected = r"$\gamma_0$ 30 deg ($\gamma_{A,max}$ 30 deg), K = 1"
    assert figures.case_label("gamma_0 30 deg (A_max 30), K=1") == expected
    assert figures.case_label("lambda +20%") == r"$\lambda$ +20%"
    assert figures.case_label("C_D -20%") == "$C_D$ -20%"


def test_summary_says_pid_uses_no_scaling():
    from fishlab.viz.tables import summary_markdown

    text = summary_markdown({"x": compare(("pid",), trials=1, duration=2.0, progress=False)})
    pid_row = next(line for line in text.splitlines() if "| pid |" in line)
    assert "identified" not in pid_row and "none (PID uses no model)" in pid_row
    assert "| data/robot.toml |" in pid_row  # the robot file the trials ran, read from them


def test_save_figure_returns_nothing(tmp_path, monkeypatch):
    import matplotlib.pyplot as plt

    from fishlab.viz.style import figure_paths, save_figure

    monkeypatch.setenv("FISHLAB_RESULTS", str(tmp_path))
    fig, _ = plt.subplots()
    assert save_figure(fig, "x_test") is None
    assert all(p.exists() for p in figure_paths("x_test"))
    plt.close(fig)
