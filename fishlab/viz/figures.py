"""Figures 4-8 of section IV-B from simulated trials (:mod:`fishlab.sim`), in the paper's layout.

* Fig. 4: one trial per controller in the tank, reference and achieved paths, desired and actual
  orientation arrows, start markers (:func:`fig4_trajectories`).
* Fig. 5 / Fig. 6: position / angle error averaged across trials over time
  (:func:`plot_mean_error`); backstepping solid blue with diamonds, PID dotted red. Fig. 6
  draws the average over each fin beat over the raw curve (thin, transparent): within a beat
  the heading wags and the raw curve hides the trend.
* Fig. 7: error scores, i.e. the time mean of each trial's error, averaged over the trials;
  error bars: the standard deviation over time, averaged over the trials (:func:`fig7_scores`).
* Fig. 8: control effort in rad s, mean over trials with their standard deviation
  (:func:`fig8_effort`).

Every axis carries its unit, every panel says what its bars and bands are.
"""

from __future__ import annotations

import itertools

import numpy as np
from matplotlib.patches import Rectangle

from fishlab.experiment.simulation import Experiment, Trial
from fishlab.settings import ExperimentConfig
from fishlab.viz.style import COLORS, new_figure, plot_reference, plot_trial

__all__ = [
    "LABELS",
    "draw_tank",
    "plot_tank_trial",
    "fig4_trajectories",
    "plot_mean_error",
    "fig5_position_error",
    "fig6_angle_error",
    "fig7_scores",
    "fig8_effort",
    "robustness_figure",
    "beat_average",
    "case_label",
]

#: Display names of the controllers.
LABELS = {"backstepping": "Backstepping", "pid": "PID"}
_STYLE = {"backstepping": {"ls": "-", "marker": "D"}, "pid": {"ls": ":", "marker": None}}


def _role(name: str) -> str:
    return name if name in COLORS else "plant"


def draw_tank(ax, config: ExperimentConfig | None = None) -> None:
    """The 2.3 m x 1.2 m enclosed area (yellow lines in Fig. 3) and its margin (dotted)."""
    cfg = ExperimentConfig.default() if config is None else config
    ax.add_patch(Rectangle((0, 0), cfg.tank_length, cfg.tank_width, fill=False, ec=COLORS["tank"], lw=2,
                           label=f"tank {cfg.tank_length:g} m x {cfg.tank_width:g} m"))  # fmt: skip
    m = cfg.tank_margin
    ax.add_patch(Rectangle((m, m), cfg.tank_length - 2 * m, cfg.tank_width - 2 * m, fill=False,
                           ec=COLORS["tank"], lw=0.8, ls=":",
                           label=f"{m:g} m wall margin (references stay inside)"))  # fmt: skip
    ax.set_xlim(-0.05, cfg.tank_length + 0.05)
    ax.set_ylim(-0.05, cfg.tank_width + 0.05)
    ax.set_aspect("equal")


def plot_tank_trial(ax, trial: Trial, arrow_every: float = 20.0, arrow_length: float = 0.08,
                    config: ExperimentConfig | None = None) -> None:  # fmt: skip
    """Fig. 4 panel: tank, reference (green, circle at its start), the trial's path (diamond at
    its start), and every ``arrow_every`` s the desired heading at the reference point (black)
    and the actual heading at the robot (the controller's colour)."""
    draw_tank(ax, config)
    ref = trial.reference_pose
    role = _role(trial.controller)
    plot_reference(ax, ref[:, 0], ref[:, 1])
    plot_trial(ax, trial.state[:, 0], trial.state[:, 1], role=role, label=LABELS.get(trial.controller))
    idx = np.searchsorted(trial.t, np.arange(0.0, trial.duration + 1e-9, arrow_every))
    idx = idx[idx < len(trial.t)]
    L = arrow_length
    ax.quiver(ref[idx, 0], ref[idx, 1], L * np.cos(ref[idx, 2]), L * np.sin(ref[idx, 2]), angles="xy",
              scale_units="xy", scale=1, color="black", width=0.004, label="desired heading")  # fmt: skip
    psi = trial.state[idx, 2]
    ax.quiver(trial.state[idx, 0], trial.state[idx, 1], L * np.cos(psi), L * np.sin(psi), angles="xy",
              scale_units="xy", scale=1, color=COLORS[role], width=0.004, alpha=0.8,
              label="actual heading")  # fmt: skip
    X, Y = trial.state[:, 0], trial.state[:, 1]
    cfg = ExperimentConfig.default() if config is None else config
    pad = 0.05  # show the whole path even where it leaves the tank (the simulation has no walls)
    ax.set_xlim(min(-pad, X.min() - pad), max(cfg.tank_length + pad, X.max() + pad))
    ax.set_ylim(min(-pad, Y.min() - pad), max(cfg.tank_width + pad, Y.max() + pad))
    ax.set_xlabel("X (m)")
    ax.set_ylabel("Y (m)")


def fig4_trajectories(trials: dict[str, Trial], **kwargs):
    """Fig. 4: one panel per controller, ``{name: Trial}``, (a), (b), ... Returns ``(fig, axes)``."""
    if not trials:
        raise ValueError("fig4_trajectories: no trial given")
    fig, axes = new_figure("double", 1, len(trials))
    axes = np.atleast_1d(axes)
    for k, (ax, (name, trial)) in enumerate(zip(axes, trials.items(), strict=True)):
        plot_tank_trial(ax, trial, **kwargs)
        ax.set_title(f"({chr(97 + k)}) {LABELS.get(name, name)}, trial seed {trial.seed}")
    # the same extents in every panel, so the paths compare at a glance
    x0, x1 = min(ax.get_xlim()[0] for ax in axes), max(ax.get_xlim()[1] for ax in axes)
    y0, y1 = min(ax.get_ylim()[0] for ax in axes), max(ax.get_ylim()[1] for ax in axes)
    for ax in axes:
        ax.set_xlim(x0, x1)
        ax.set_ylim(y0, y1)
    for ax in axes:
        ax.legend(loc="upper left", fontsize=6)
    return fig, axes


def beat_average(t, y, period: float):
    """``y`` averaged over consecutive fin beats of ``period`` s: ``(beat centres (s), means)``.

    Only complete beats are averaged (on the uniform grid ``t``)."""
    t, y = np.asarray(t, float), np.asarray(y, float)
    edges = np.arange(t[0], t[-1] + 1e-9, period)
    if len(edges) < 2:
        return t[:0], y[:0]
    idx = np.searchsorted(t, edges)
    means = np.array([y[a:b].mean() for a, b in itertools.pairwise(idx) if b > a])
    centres = (edges[:-1] + period / 2)[: len(means)]
    return centres, means


def plot_mean_error(ax, experiment: Experiment, kind: str = "position",
                    beat_mean: bool | None = None) -> None:  # fmt: skip
    """Figs. 5 / 6: each controller's error averaged across its trials over time (m or deg).

    ``beat_mean`` (default: for the orientation error) draws the average over each fin beat
    (``T_p`` of the trials' robot, 1 s) over the raw across-trial mean (thin, transparent)."""
    beat_mean = kind == "orientation" if beat_mean is None else beat_mean
    for name in experiment.controllers:
        t, e = experiment.mean_curve(name, kind)
        y = e if kind == "position" else np.degrees(e)
        style = _STYLE.get(name, {"ls": "--", "marker": None})
        color, label = COLORS[_role(name)], LABELS.get(name, name)
        if beat_mean:
            period = float(np.median(experiment.trials[name][0].beat_period)) if len(
                experiment.trials[name][0].beat_period) else 1.0  # fmt: skip
            ax.plot(t, y, color=color, lw=0.6, alpha=0.3, label=f"{label}, raw")
            tb, yb = beat_average(t, y, period)
            ax.plot(tb, yb, color=color, ls=style["ls"], marker=style["marker"], ms=4,
                    markevery=max(1, len(tb) // 16),
                    label=f"{label}, mean over each {period:g} s beat")  # fmt: skip
        else:
            ax.plot(t, y, color=color, ls=style["ls"], marker=style["marker"], ms=4,
                    markevery=max(1, len(t) // 16), label=label)  # fmt: skip
    ax.set_xlabel("time (s)")
    ax.set_ylabel("position error (m)" if kind == "position" else "angle error (deg)")
    ax.set_xlim(0, experiment.trials[experiment.controllers[0]][0].duration)
    ax.set_ylim(bottom=0)
    ax.legend(fontsize=7)


def fig5_position_error(experiment: Experiment):
    """Fig. 5: averaged position error. Returns ``(fig, ax)``."""
    fig, ax = new_figure("single")
    plot_mean_error(ax, experiment, "position")
    ax.set_title(f"position error, mean over {_n_trials(experiment)} trials")
    return fig, ax


def fig6_angle_error(experiment: Experiment):
    """Fig. 6: averaged angle error. Returns ``(fig, ax)``."""
    fig, ax = new_figure("single")
    plot_mean_error(ax, experiment, "orientation")
    ax.set_title(f"angle error, mean over {_n_trials(experiment)} trials")
    return fig, ax


def _n_trials(experiment: Experiment) -> int:
    return min(len(v) for v in experiment.trials.values())


def _bars(ax, names, values, errors, ylabel):
    x = np.arange(len(names))
    colors = [COLORS[_role(n)] for n in names]
    ax.bar(x, values, yerr=errors, color=colors, capsize=6, alpha=0.85)
    ax.set_xticks(x, [LABELS.get(n, n) for n in names])
    ax.set_ylabel(ylabel)
    ax.grid(axis="x", visible=False)


def fig7_scores(experiment: Experiment):
    """Fig. 7: (a) position and (b) angle error scores. A bar is the time mean of a trial's error,
    averaged over the trials; its error bar is the standard deviation of the error over time,
    averaged over the trials (how much the error varies along a trial, as in the paper's Fig. 7).
    Returns ``(fig, axes)``."""
    s = experiment.summary()
    names = experiment.controllers
    n_trials = _n_trials(experiment)
    fig, axes = new_figure("double", 1, 2)
    _bars(axes[0], names, [s[n]["position_error_m"] for n in names],
          [s[n]["position_error_std_m"] for n in names], "position error score (m)")  # fmt: skip
    _bars(axes[1], names, [s[n]["orientation_error_deg"] for n in names],
          [s[n]["orientation_error_std_deg"] for n in names], "angle error score (deg)")  # fmt: skip
    axes[0].set_title("(a) position error score")
    axes[1].set_title("(b) angle error score")
    fig.suptitle(f"bars: time mean of the error, mean over {n_trials} trials; error bars: std over "
                 f"time (mean over {n_trials} trials)", fontsize=8)  # fmt: skip
    return fig, axes


def fig8_effort(experiment: Experiment):
    """Fig. 8: control effort ``int (gamma_AR + gamma_AL) dt`` in rad s, mean over the trials with
    their standard deviation as error bars. Returns ``(fig, ax)``."""
    s = experiment.summary()
    names = experiment.controllers
    per_trial = {n: [tr.effort() for tr in experiment.trials[n]] for n in names}
    fig, ax = new_figure("single")
    _bars(ax, names, [s[n]["effort"] for n in names], [float(np.std(per_trial[n])) for n in names],
          r"control effort $\int(\gamma_{AR}+\gamma_{AL})\,dt$ (rad s)")  # fmt: skip
    ax.set_title(f"control effort: mean ± std over {_n_trials(experiment)} trials", fontsize=9)
    return fig, ax


_METRIC_LABELS = {
    "orientation_error_deg": "angle error score (deg)",
    "position_error_m": "position error score (m)",
    "effort": "control effort (rad s)",
}

#: How the robustness studies' case labels are shown: raw names -> symbols with units.
_CASE_SYMBOLS = (
    ("gamma_0", r"$\gamma_0$"),
    ("A_max", r"$\gamma_{A,max}$"),
    ("lambda", r"$\lambda$"),
    ("C_D", r"$C_D$"),
    ("C_L", r"$C_L$"),
    ("C_M", r"$C_M$"),
    ("K=1", "K = 1"),
)


def case_label(case: str) -> str:
    """A robustness case name with the paper's symbols, e.g. ``"gamma_0 30 deg (A_max 30), K=1"``
    -> ``"$\\gamma_0$ 30 deg ($\\gamma_{A,max}$ 30 deg), K = 1"``."""
    import re

    out = case
    for raw, pretty in _CASE_SYMBOLS:
        out = out.replace(raw, pretty)
    return re.sub(r"(\$\\gamma_\{A,max\}\$ \d+(?:\.\d+)?)\)", r"\1 deg)", out)


def robustness_figure(rows: list[dict], metric: str = "orientation_error_deg", ylabel: str | None = None):
    """Grouped bars of one metric per study case, with error bars when the rows carry the spread.

    ``rows``: :func:`fishlab.experiment.robustness.run_robustness` /
    :func:`~fishlab.experiment.robustness.experiment_case_rows` rows (``case``, ``controller``, the
    mean ``metric`` and its sample standard deviation over the seeds ``<metric>_std``, ``trials``;
    optional ``label``, the tick label with symbols and units, and ``study``, which separates the
    groups with a thin line). The bars are the means over the seeds, the error bars +-1 std over
    the seeds (none for a single seed); the legend says so and gives the seeds per case.

    Returns ``(fig, ax)``.
    """
    if not rows:
        raise ValueError("robustness_figure: no rows")
    cases = list(dict.fromkeys(r["case"] for r in rows))
    names = list(dict.fromkeys(r["controller"] for r in rows))
    first = {c: next(r for r in rows if r["case"] == c) for c in cases}
    fig, ax = new_figure("double")
    width = 0.8 / len(names)
    x = np.arange(len(cases))
    for j, name in enumerate(names):
        mine = [next((r for r in rows if r["case"] == c and r["controller"] == name), None) for c in cases]
        vals = [np.nan if r is None else r[metric] for r in mine]
        errs = np.array([np.nan if r is None else r.get(f"{metric}_std", np.nan) for r in mine], dtype=float)
        xs = x + (j - (len(names) - 1) / 2) * width
        ax.bar(xs, vals, width, color=COLORS[_role(name)], label=LABELS.get(name, name), alpha=0.85)
        shown = np.isfinite(errs)  # no bar where there is no spread (a single seed)
        if shown.any():
            ax.errorbar(xs[shown], np.asarray(vals, dtype=float)[shown], yerr=errs[shown], fmt="none",
                        ecolor="k", elinewidth=1.0, capsize=2.5)  # fmt: skip
    studies = [first[c].get("study") for c in cases]
    for i in range(1, len(cases)):
        if studies[i] != studies[i - 1]:
            ax.axvline(i - 0.5, color="0.6", lw=0.8)
    ax.set_xticks(x, [first[c].get("label") or case_label(c) for c in cases], rotation=30, ha="right",
                  fontsize=8)  # fmt: skip
    ax.set_ylabel(ylabel or _METRIC_LABELS.get(metric, metric))
    seeds = sorted({r["trials"] for r in rows if "trials" in r})
    has_spread = any(np.isfinite(r.get(f"{metric}_std", np.nan)) for r in rows)
    spread = "bars: mean over the seeds; error bars: ±1 std over the seeds" if has_spread else "bars: means"
    if seeds:
        spread += f"\n(seeds per case: {', '.join(map(str, seeds))})"
    handles, labels = ax.get_legend_handles_labels()
    fig.legend(handles, labels, title=spread.replace("; ", ";\n"), title_fontsize=7,
               loc="outside right upper")  # fmt: skip
    ax.grid(axis="x", visible=False)
    return fig, ax
