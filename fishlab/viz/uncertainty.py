"""Figures of the claims decided with their uncertainty (notebook 06): each claim's bootstrap CIs
on both seed blocks (:func:`claims_interval_figure`) and the tie-break band's effort against
steady state (:func:`tie_break_figure`).

May import: the core and :mod:`fishlab.experiment` (the results it draws).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import matplotlib as mpl
import numpy as np

from fishlab.viz.style import COLORS, new_figure

__all__ = ["STATUS_COLORS", "claims_interval_figure", "tie_break_figure"]

#: Marker colours of the three statuses.
STATUS_COLORS = {"reproduced": "#2ca02c", "inconclusive": "#ff7f0e", "not reproduced": "#d62728"}
_TITLES = {"position_score": "(a) position", "orientation_score": "(b) orientation",
           "steady_state": "(c) steady state", "effort": "(d) effort", "solve_time": "(e) solve time",
           "heading_steps": "(f) t >= 150 s"}  # fmt: skip


def claims_interval_figure(blocks: Mapping[str, Mapping]):
    """One panel per claim: for each block (``{label: {claim key: ClaimDecision}}``) and each of
    the claim's contrasts the mean over the seeds (marker, coloured by its status) and its
    bootstrap CI (bar); the claim holds where the whole bar is left of 0 (dashed line).
    Returns ``(fig, axes)``."""
    labels = list(blocks)
    keys = list(next(iter(blocks.values())))
    fig, axes = new_figure("tall", 3, 2)
    for ax, key in zip(axes.flat, keys, strict=False):
        ticks, names = [], []
        y = 0
        for label in labels:
            d = blocks[label][key]
            for iv in d.intervals:
                color = STATUS_COLORS.get(iv.status, "k")
                if np.isfinite(iv.low):
                    ax.plot([iv.low, iv.high], [y, y], color=color, lw=3, solid_capstyle="butt")
                ax.plot([iv.estimate], [y], "o", color=color, ms=5)
                ticks.append(y)
                names.append(f"{label}: {iv.label}")
                y -= 1
        ax.axvline(0.0, color="k", ls="--", lw=0.8)
        ax.set_yticks(ticks, names, fontsize=6)
        ax.set_xlabel(f"contrast ({d.unit})", fontsize=8)
        statuses = ", ".join(blocks[b][key].status for b in labels)
        ax.set_title(f"{_TITLES.get(key, key)}: {statuses}", fontsize=8)
        ax.grid(axis="y", visible=False)
    for ax in list(axes.flat)[len(keys):]:
        ax.set_axis_off()
    return fig, axes


def tie_break_figure(bands: Sequence, bound_deg: float):
    """Effort against steady state for each tie-break band (:class:`BandRow`): ``x`` backstepping's
    effort minus PID's (rad s; the effort claim needs it below 0), ``y`` backstepping's
    steady-state orientation error (deg; the claim needs it at most ``bound_deg``), both means over
    the seeds with their bootstrap CIs (error bars) and the single trials (dots; effort paired with
    the PID trial of the same seed). Returns
    ``(fig, ax)``."""
    fig, ax = new_figure("single")
    cmap = mpl.colormaps["viridis"]
    for i, r in enumerate(bands):
        eff = r.decisions["effort"].intervals[0]
        ss_bound = r.decisions["steady_state"].intervals[1]  # backstepping - bound
        color = cmap(i / max(1, len(bands) - 1))
        effort = np.array([row["effort"] for row in r.rows])
        steady = np.array([row["steady_state_orientation_error_deg"] for row in r.rows])
        pid_effort = np.array([row["effort"] for row in r.pid_rows])
        ax.plot(effort - pid_effort, steady, ".", color=color, alpha=0.35, ms=4)
        x, y = eff.estimate, ss_bound.estimate + bound_deg
        ax.errorbar([x], [y], xerr=[[x - eff.low], [eff.high - x]],
                    yerr=[[ss_bound.estimate - ss_bound.low], [ss_bound.high - ss_bound.estimate]],
                    fmt="D", color=color, capsize=3,
                    label=r.label + (" (file)" if r.default else ""))  # fmt: skip
    ax.axvline(0.0, color=COLORS["pid"], ls="--", lw=0.8)
    ax.axhline(bound_deg, color="k", ls=":", lw=0.8)
    ax.set_xlabel("backstepping - PID effort (rad s)")
    ax.set_ylabel("backstepping steady-state error (deg)")
    ax.legend(fontsize=7)
    return fig, ax
