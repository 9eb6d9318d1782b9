"""Figures of notebook 10 (how a 1e-12 m change of the initial state grows in the closed loop).

May import: the core, :mod:`fishlab.experiment` and :mod:`fishlab.viz`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from fishlab.experiment.sensitivity import GrowthDecomposition, PerturbedPair, divergence

__all__ = ["plot_divergence", "plot_step_growth"]

_STYLES = ("-", "--", "-.", ":")


def _curve(ax, pair: PerturbedPair, label: str, color, style: str = "-"):
    t, pos, _ = divergence(*pair.trials)
    ax.semilogy(t, np.where(pos > 0, pos, np.nan), style, color=color, lw=1.0, label=label)


def plot_divergence(seeds: Sequence[PerturbedPair], variants: Mapping[str, PerturbedPair], floor: float,
                    ceiling: float):  # fmt: skip
    """The distance between the true positions of the two trials of each pair against time (m, log
    scale): (a) every seed's backstepping and PID pair, (b) one seed's pairs under other loop
    settings ``{label: PerturbedPair}``; dotted lines at the fit window ``floor``, ``ceiling`` (m)."""
    from fishlab.viz.style import COLORS, new_figure

    if not seeds or not variants:
        raise ValueError("plot_divergence: need the seeds' pairs and the variants")
    fig, (left, right) = new_figure("double", 1, 2, sharey=True)
    for pair in seeds:
        first = pair is next(p for p in seeds if p.controller == pair.controller)
        _curve(left, pair, pair.controller if first else None, COLORS[pair.controller])
    palette = ("plant", "averaged", "identified", "tank", "reference", "pid", "backstepping")
    for k, (label, pair) in enumerate(variants.items()):
        color = COLORS["pid"] if pair.controller == "pid" else COLORS[palette[k % len(palette)]]
        _curve(right, pair, label, color, _STYLES[k % len(_STYLES)])
    shown = ", ".join(str(p.seed) for p in seeds if p.controller == seeds[0].controller)
    titles = (f"(a) seeds {shown}", f"(b) seed {next(iter(variants.values())).seed}")
    for ax, title in zip((left, right), titles, strict=True):
        for level in (floor, ceiling):
            ax.axhline(level, color="0.6", ls=":", lw=0.8)
        ax.set(xlabel="t (s)", title=title)
        ax.legend(fontsize=7, loc="lower right")
    left.set_ylabel(r"$|\Delta X, \Delta Y|$ of the true states (m)")
    return fig


def plot_step_growth(steps: Mapping[str, np.ndarray], decomposition: GrowthDecomposition,
                     first_divergence: int | None, t_s: float = 1.0):  # fmt: skip
    """One pair's difference through each control step
    (:func:`fishlab.experiment.sensitivity.step_differences`): the controller's input position (m),
    the nominal inputs ``|dv|_Q`` and the commands (rad or -), log scale, with the allocation's
    jumps (:class:`GrowthDecomposition`) and the first divergence marked; the time axis shows the
    growth until saturation and as long again after it."""
    from fishlab.viz.style import COLORS, new_figure

    fig, ax = new_figure("single")
    t = steps["t"]
    lines = (("position", r"input $|\Delta X, \Delta Y|$ (m)", "plant"),
             ("v", r"$|\Delta v|_Q$ (eq. 36, 39)", "averaged"),
             ("command", r"command $\max|\Delta(\gamma_{AR}, \gamma_{AL}, \zeta_f)|$", "backstepping"))
    for key, label, role in lines:
        y = steps[key]
        ax.semilogy(t, np.where(y > 0, y, np.nan), ".-", ms=3, lw=0.8, color=COLORS[role], label=label)
    jumps = [k for k, kind in enumerate(decomposition.kind) if kind == "jump"]
    for n, k in enumerate(jumps):
        ax.axvline(k * t_s, color=COLORS["pid"], lw=0.8, ls="--",
                   label="allocation jumps" if n == 0 else None)  # fmt: skip
    if first_divergence is not None:
        ax.axvline(first_divergence * t_s, color=COLORS["reference"], lw=0.8, ls=":",
                   label="first command difference > 1e-9")  # fmt: skip
    ax.axvspan(decomposition.steps * t_s, t[-1] if t.size else decomposition.steps * t_s, color="0.92",
               lw=0, label="after saturation")  # fmt: skip
    t_end = float(t[-1]) if t.size else decomposition.steps * t_s
    ax.set_xlim(0.0, min(t_end, 2.0 * decomposition.steps * t_s + 10.0))  # the growth, and some of the rest
    ax.set(xlabel="control step t_k (s)", ylabel="difference between the two trials")
    ax.legend(fontsize=6, loc="lower right")
    return fig
