"""Figures of notebook 08 (yaw authority and the slender-body variant).

May import: the core, :mod:`fishlab.experiment` and :mod:`fishlab.viz`.
"""

from __future__ import annotations

import numpy as np

from fishlab.experiment.simulation import Trial
from fishlab.experiment.yaw import BeatYaw, YawSweep

__all__ = ["plot_comparison_trials", "plot_within_beat_yaw", "plot_yaw_ratio_sweep"]


def plot_comparison_trials(trials: dict[str, Trial]):
    """One tank panel per ``{title: Trial}`` (:func:`fishlab.viz.figures.plot_tank_trial`)."""
    from fishlab.viz.figures import plot_tank_trial, tank_legend
    from fishlab.viz.style import new_figure

    if not trials:
        raise ValueError("plot_comparison_trials: no trial given")
    # three tank panels (2.3 m x 1.2 m each) fill a shorter figure: no empty band above them
    fig, axes = new_figure("double_short" if len(trials) > 2 else "double", 1, len(trials))
    axes = np.atleast_1d(axes)
    for k, (ax, (title, trial)) in enumerate(zip(axes, trials.items(), strict=True)):
        plot_tank_trial(ax, trial)
        ax.set_title(f"({chr(97 + k)}) {title}")
    tank_legend(fig, axes, ncols=5)
    return fig, axes


def plot_within_beat_yaw(beats: dict[str, BeatYaw], averaged_omega: float):
    """The plant's yaw rate over one steady beat for each ``{label: BeatYaw}`` (the first also as
    its least-squares multiple of the fin rate) and the averaged model's turn rate (rad/s)."""
    from fishlab.viz.style import COLORS, new_figure

    if not beats:
        raise ValueError("plot_within_beat_yaw: no beat given")
    fig, ax = new_figure("single")
    roles = ("plant", "identified", "backstepping", "pid")
    for (name, b), role in zip(beats.items(), roles, strict=False):
        label = f"plant, {name} $J_3$ (mean {b.mean_omega:+.3f} rad/s)"
        ax.plot(b.t, b.omega, color=COLORS[role], label=label)
    first = next(iter(beats.values()))
    ax.plot(first.t, first.rate_gain * first.fin_rate, "--", color=COLORS["averaged"], lw=1,
            label=rf"{first.rate_gain:.3f} x fin rate $\dot\gamma_R$ (least squares)")  # fmt: skip
    ax.axhline(averaged_omega, color=COLORS["reference"], ls=":",
               label=f"averaged model, K = 1 ({averaged_omega:+.3f} rad/s)")  # fmt: skip
    ax.set(xlabel="time into the beat (s)", ylabel=r"$\omega_z$ (rad/s)")
    ax.set_ylim(top=max(1.1, ax.get_ylim()[1]))
    ax.legend(fontsize=7, loc="lower right")
    return fig


def plot_yaw_ratio_sweep(sweep: YawSweep, marked: float | None = None, marked_label: str = ""):
    """Plant over averaged-model mean yaw rate against ``J3`` / ``J3`` (Table I) on a log axis
    labelled at the whole-number multipliers swept (all of them if none is whole), with the ratio 1
    (the averaged model) and an optional vertical line at the multiplier ``marked``; every line is
    in the legend."""
    from matplotlib.ticker import FixedLocator, NullFormatter, NullLocator

    from fishlab.viz.style import COLORS, new_figure

    fig, ax = new_figure("single")
    ax.semilogx(sweep.multipliers, sweep.ratio, "o-", color=COLORS["plant"], label="plant / averaged (K = 1)")
    if marked is not None:
        ax.axvline(marked, color=COLORS["identified"], ls=":", label=marked_label)
    ax.axhline(1.0, color=COLORS["averaged"], ls="--", lw=1, label="1: the averaged model's turn rate")
    swept = [float(m) for m in sweep.multipliers]
    ticks = [m for m in swept if m.is_integer()] or swept
    ax.xaxis.set_major_locator(FixedLocator(ticks))
    ax.set_xticklabels([f"{m:.3g}" for m in ticks])
    ax.xaxis.set_minor_locator(NullLocator())
    ax.xaxis.set_minor_formatter(NullFormatter())
    ax.set(xlabel=r"$J_3$ / $J_3$(Table I) (log scale)", ylabel=r"mean $\omega_z$: plant / averaged model")
    ax.set_ylim(top=max(1.1, ax.get_ylim()[1]))
    ax.legend(fontsize=7, loc="lower right")
    return fig
