"""Figures 4-8 of section IV-B from simulated trials (:mod:`fishlab.sim`), in the paper's layout.

* Fig. 4: one trial per controller in the tank, reference and achieved paths, desired and actual
  orientation arrows, start and end markers, one legend for both panels outside the tank
  (:func:`fig4_trajectories`).
* Fig. 5 / Fig. 6: position / angle error averaged across trials over time
  (:func:`plot_mean_error`); backstepping solid blue with diamonds, PID dotted red. Fig. 6
  draws the mean over each fin beat as a line over a light band, the range of the curve within
  that beat: within a beat the heading wags, and the raw curve hides the trend.
* Fig. 7: error scores, i.e. the time mean of each trial's error, averaged over the trials (bars),
  each trial's score (dots); error bars: the standard deviation over time, averaged over the
  trials (:func:`fig7_scores`).
* Fig. 8: control effort in rad s, each trial (dots) and the mean +- std over the trials with the
  values printed; the axis does not start at zero, so that a difference of a few per cent shows
  (:func:`fig8_effort`).

Every axis carries its unit, every panel says what its bars and bands are.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
from matplotlib.container import ErrorbarContainer
from matplotlib.patches import Rectangle

from fishlab.experiment.simulation import Experiment, Trial
from fishlab.settings import ExperimentConfig
from fishlab.viz.style import COLORS, new_figure, plot_reference, plot_trial

__all__ = [
    "LABELS",
    "draw_tank",
    "plot_tank_trial",
    "tank_legend",
    "fig4_trajectories",
    "plot_mean_error",
    "fig5_position_error",
    "fig6_angle_error",
    "fig7_scores",
    "fig8_effort",
    "robustness_figure",
    "beat_average",
    "beat_statistics",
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
                           label=f"tank wall ({cfg.tank_length:g} m x {cfg.tank_width:g} m)"))  # fmt: skip
    m = cfg.tank_margin
    ax.add_patch(Rectangle((m, m), cfg.tank_length - 2 * m, cfg.tank_width - 2 * m, fill=False,
                           ec=COLORS["tank"], lw=0.8, ls=":",
                           label=f"{m:g} m wall margin (references stay inside)"))  # fmt: skip
    ax.set_xlim(-0.05, cfg.tank_length + 0.05)
    ax.set_ylim(-0.05, cfg.tank_width + 0.05)
    ax.set_aspect("equal")


def plot_tank_trial(ax, trial: Trial, arrow_every: float = 20.0, arrow_length: float = 0.08,
                    config: ExperimentConfig | None = None,
                    controller: str | None = None) -> None:  # fmt: skip
    """Fig. 4 panel: tank, reference (green, open circle at its start), the trial's path (diamond at
    its start, cross at its end), and every ``arrow_every`` s the desired heading at the reference
    point (black) and the actual heading at the robot (the controller's colour). Every artist has
    a legend label (:func:`tank_legend` collects them). ``controller``: the controller's name for
    colour and labels (default: the trial's)."""
    draw_tank(ax, config)
    ref = trial.reference_pose
    controller = trial.controller if controller is None else controller
    role = _role(controller)
    name = LABELS.get(controller, controller)
    plot_reference(ax, ref[:, 0], ref[:, 1], label="reference path", start_label="reference start")
    plot_trial(ax, trial.state[:, 0], trial.state[:, 1], role=role, label=f"{name} path",
               start_label=f"{name} start", end_label=f"{name} end")  # fmt: skip
    idx = np.searchsorted(trial.t, np.arange(0.0, trial.duration + 1e-9, arrow_every))
    idx = idx[idx < len(trial.t)]
    L = arrow_length
    ax.quiver(ref[idx, 0], ref[idx, 1], L * np.cos(ref[idx, 2]), L * np.sin(ref[idx, 2]), angles="xy",
              scale_units="xy", scale=1, color="black", width=0.004,
              label=f"desired heading (every {arrow_every:g} s)")  # fmt: skip
    psi = trial.state[idx, 2]
    ax.quiver(trial.state[idx, 0], trial.state[idx, 1], L * np.cos(psi), L * np.sin(psi), angles="xy",
              scale_units="xy", scale=1, color=COLORS[role], width=0.004, alpha=0.8,
              label=f"{name} heading")  # fmt: skip
    X, Y = trial.state[:, 0], trial.state[:, 1]
    cfg = ExperimentConfig.default() if config is None else config
    pad = 0.05  # show the whole path even where it leaves the tank (a loop without walls)
    ax.set_xlim(min(-pad, X.min() - pad), max(cfg.tank_length + pad, X.max() + pad))
    ax.set_ylim(min(-pad, Y.min() - pad), max(cfg.tank_width + pad, Y.max() + pad))
    ax.set_xlabel("X (m)")
    ax.set_ylabel("Y (m)")


def tank_legend(fig, axes, ncols: int = 4):
    """One legend for tank panels (:func:`plot_tank_trial`), below them, outside the tank: every
    label of every panel once, in the order met. Returns the legend."""
    handles, labels = [], []
    for ax in np.ravel(axes):
        for h, lab in zip(*ax.get_legend_handles_labels(), strict=True):
            if lab not in labels:
                handles.append(h)
                labels.append(lab)
    return fig.legend(handles, labels, loc="outside lower center", ncols=ncols, fontsize=7)


def fig4_trajectories(trials: dict[str, Trial], **kwargs):
    """Fig. 4: one panel per controller, ``{name: Trial}``, (a), (b), ..., with one legend below
    the panels. Returns ``(fig, axes)``."""
    if not trials:
        raise ValueError("fig4_trajectories: no trial given")
    fig, axes = new_figure("double", 1, len(trials))
    axes = np.atleast_1d(axes)
    for k, (ax, (name, trial)) in enumerate(zip(axes, trials.items(), strict=True)):
        plot_tank_trial(ax, trial, controller=name, **kwargs)
        ax.set_title(f"({chr(97 + k)}) {LABELS.get(name, name)}, trial seed {trial.seed}")
    # the same extents in every panel, so the paths compare at a glance
    x0, x1 = min(ax.get_xlim()[0] for ax in axes), max(ax.get_xlim()[1] for ax in axes)
    y0, y1 = min(ax.get_ylim()[0] for ax in axes), max(ax.get_ylim()[1] for ax in axes)
    for ax in axes:
        ax.set_xlim(x0, x1)
        ax.set_ylim(y0, y1)
    tank_legend(fig, axes)
    return fig, axes


def beat_average(t, y, period: float):
    """``y`` averaged over consecutive fin beats of ``period`` s: ``(beat centres (s), means)``.

    Only complete beats are averaged (on the uniform grid ``t``)."""
    centres, means, _, _ = beat_statistics(t, y, period)
    return centres, means


def beat_statistics(t, y, period: float):
    """``y`` over consecutive fin beats of ``period`` s: ``(beat centres (s), means, minima,
    maxima)``, one value per complete beat (on the uniform grid ``t``)."""
    t, y = np.asarray(t, float), np.asarray(y, float)
    edges = np.arange(t[0], t[-1] + 1e-9, period)
    if len(edges) < 2:
        return t[:0], y[:0], y[:0], y[:0]
    idx = np.searchsorted(t, edges)
    spans = [(a, b) for a, b in itertools.pairwise(idx) if b > a]
    means = np.array([y[a:b].mean() for a, b in spans])
    lows = np.array([y[a:b].min() for a, b in spans])
    highs = np.array([y[a:b].max() for a, b in spans])
    centres = (edges[:-1] + period / 2)[: len(means)]
    return centres, means, lows, highs


def plot_mean_error(ax, experiment: Experiment, kind: str = "position",
                    beat_mean: bool | None = None) -> None:  # fmt: skip
    """Figs. 5 / 6: each controller's error averaged across its trials over time (m or deg).

    ``beat_mean`` (default: for the orientation error) draws, per fin beat (``T_p`` of the trials'
    robot, 1 s), the mean of that curve as a line over a light band spanning its minimum to its
    maximum within the beat (the within-beat wag); the legend says so."""
    beat_mean = kind == "orientation" if beat_mean is None else beat_mean
    for name in experiment.controllers:
        t, e = experiment.mean_curve(name, kind)
        y = e if kind == "position" else np.degrees(e)
        style = _STYLE.get(name, {"ls": "--", "marker": None})
        color, label = COLORS[_role(name)], LABELS.get(name, name)
        if beat_mean:
            periods = experiment.trials[name][0].beat_period
            period = float(np.median(periods)) if len(periods) else 1.0
            tb, yb, lo, hi = beat_statistics(t, y, period)
            ax.fill_between(tb, lo, hi, color=color, alpha=0.2, lw=0,
                            label=f"{label}, range within each beat")  # fmt: skip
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
    ax.set_title(f"position error, mean over {_trials(experiment)}")
    return fig, ax


def fig6_angle_error(experiment: Experiment):
    """Fig. 6: averaged angle error. Returns ``(fig, ax)``."""
    fig, ax = new_figure("single")
    plot_mean_error(ax, experiment, "orientation")
    ax.set_title(f"angle error, mean over {_trials(experiment)};\nline: mean over each fin beat, "
                 "band: its range within the beat", fontsize=9)  # fmt: skip
    return fig, ax


def _n_trials(experiment: Experiment) -> int:
    return min(len(v) for v in experiment.trials.values())


def _trials(experiment: Experiment) -> str:
    """``"1 trial"`` or ``"<n> trials"`` (the fewest any controller has)."""
    n = _n_trials(experiment)
    return "1 trial" if n == 1 else f"{n} trials"


def _scores(ax, experiment: Experiment, key: str, std_key: str, ylabel: str) -> None:
    """Fig. 7 panel: per controller the mean over the trials of the time-averaged error (bar), its
    standard deviation over time averaged over the trials (error bar) and each trial's score (dots)."""
    names = experiment.controllers
    s = experiment.summary()
    x = np.arange(len(names))
    for i, name in enumerate(names):
        color = COLORS[_role(name)]
        ax.bar(i, s[name][key], yerr=s[name][std_key], color=color, capsize=6, alpha=0.85,
               label="score: mean over the trials" if i == 0 else None)  # fmt: skip
        per_trial = [tr.metrics()[key] for tr in experiment.trials[name]]
        jitter = np.linspace(-0.12, 0.12, len(per_trial)) if len(per_trial) > 1 else np.zeros(1)
        ax.plot(i + jitter, per_trial, "o", ms=3.5, mfc="white", mec="k", mew=0.8, zorder=3,
                label="one trial's score" if i == 0 else None)  # fmt: skip
    ax.set_xticks(x, [LABELS.get(n, n) for n in names])
    ax.set_ylabel(ylabel)
    ax.grid(axis="x", visible=False)


def fig7_scores(experiment: Experiment):
    """Fig. 7: (a) position and (b) angle error scores. A trial's score is the time mean of its
    error; a bar is the mean of the scores over the trials, the dots are the trials' own scores,
    and an error bar is the standard deviation of the error over time, averaged over the trials
    (how much the error varies along a trial, as in the paper's Fig. 7). Returns ``(fig, axes)``."""
    fig, axes = new_figure("double", 1, 2)
    _scores(axes[0], experiment, "position_error_m", "position_error_std_m",
            "position error score (m)\n= time mean of the position error")  # fmt: skip
    _scores(axes[1], experiment, "orientation_error_deg", "orientation_error_std_deg",
            "angle error score (deg)\n= time mean of the angle error")  # fmt: skip
    axes[0].set_title("(a) position error score")
    axes[1].set_title("(b) angle error score")
    handles, labels = axes[0].get_legend_handles_labels()
    handles.append(next(c for c in axes[0].containers if isinstance(c, ErrorbarContainer)))
    labels.append(f"error bar: std of the error over time, mean over the {_trials(experiment)}")
    fig.legend(handles, labels, loc="outside lower center", ncols=3, fontsize=7)
    fig.suptitle(f"Error scores over {_trials(experiment)} per controller", fontsize=9)
    return fig, axes


def fig8_effort(experiment: Experiment):
    """Fig. 8: control effort ``int (gamma_AR + gamma_AL) dt`` in rad s: each trial (dots), the mean
    over the trials with their standard deviation (marker and error bar), and the values printed.
    The axis spans the data, not zero: the controllers' efforts can differ by a few per cent.
    Returns ``(fig, ax)``."""
    s = experiment.summary()
    names = experiment.controllers
    fig, ax = new_figure("single")
    for i, name in enumerate(names):
        color = COLORS[_role(name)]
        per_trial = np.array([tr.effort() for tr in experiment.trials[name]])
        std = float(np.std(per_trial, ddof=1)) if len(per_trial) > 1 else math.nan  # one trial: no spread
        jitter = np.linspace(-0.1, 0.1, len(per_trial)) if len(per_trial) > 1 else np.zeros(1)
        ax.plot(i - 0.18 + jitter, per_trial, "o", ms=3.5, mfc="white", mec=color, mew=1.0,
                label="one trial" if i == 0 else None)  # fmt: skip
        ax.errorbar(i + 0.12, s[name]["effort"], yerr=None if math.isnan(std) else std, fmt="D", color=color,
                    ms=7, capsize=5, label="mean ± std over the trials" if i == 0 else None)  # fmt: skip
        value = f"{s[name]['effort']:.1f}" + ("" if math.isnan(std) else f" ± {std:.1f}")
        ax.annotate(f"{value} rad s", (i + 0.12, s[name]["effort"]),
                    xytext=(10, 0), textcoords="offset points", va="center", fontsize=8)  # fmt: skip
    ax.set_xticks(range(len(names)), [LABELS.get(n, n) for n in names])
    ax.set_xlim(-0.6, len(names) - 0.2)
    lo, hi = ax.get_ylim()
    pad = 0.15 * (hi - lo)
    ax.set_ylim(lo - pad, hi + pad)
    ax.set_ylabel(r"control effort $\int(\gamma_{AR}+\gamma_{AL})\,dt$ (rad s)")
    ax.set_title(f"control effort, {_trials(experiment)} per controller\n(axis not from zero)",
                 fontsize=9)  # fmt: skip
    ax.grid(axis="x", visible=False)
    ax.legend(fontsize=7, loc="best")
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
