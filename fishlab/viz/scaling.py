"""Figures of notebook 02 (the scaling functions K_fx, K_fy, K_m of eq. 10): point values and
fit, trajectory validation, sensitivity to the bias ``gamma_0``.

May import: the core, :mod:`fishlab.scaling` and :mod:`fishlab.viz.style`.
"""

from __future__ import annotations

import math

import numpy as np

from fishlab.model import BeatPair
from fishlab.scaling import COMPONENTS, TrajectoryComparison

__all__ = ["plot_bias_sensitivity", "plot_point_values", "plot_validation_errors", "plot_validation_paths",
           "zeta_axis"]  # fmt: skip

_ROLES = ("backstepping", "reference", "averaged", "pid", "identified")


def zeta_axis(ax, zeta_max: float = 3.5) -> None:
    """A logarithmic ``zeta`` axis with plain tick labels over ``[1/zeta_max, zeta_max]``."""
    ax.set_xscale("log")
    ticks = [1 / zeta_max, 0.5, 1.0, 2.0, zeta_max]
    ax.set_xticks(ticks, [f"1/{zeta_max:g}", "0.5", "1", "2", f"{zeta_max:g}"])
    ax.minorticks_off()
    ax.set_xlabel(r"$\zeta$")


def plot_point_values(scaling, points: dict, amplitudes, zeta_min: float, zeta_max: float):
    """The fitted ``K(gamma_A, zeta)`` (lines) and the runs' point values (markers; ``x`` for
    symmetric runs, open for weak ones) of :func:`fishlab.scaling.point_values`, one panel per
    component, one colour per amplitude in ``amplitudes`` (rad)."""
    from fishlab.viz.style import COLORS, new_figure

    zeta_line = np.geomspace(zeta_min, zeta_max, 200)
    fig, axes = new_figure("double", 1, 3)
    for k, (ax, name) in enumerate(zip(axes, COMPONENTS, strict=True)):
        for gA, role in zip(amplitudes, _ROLES, strict=False):
            color = COLORS[role]
            label = rf"{math.degrees(gA):.0f}$^\circ$"
            ax.plot(zeta_line, scaling.values(gA, zeta_line)[k], color=color, label=label)
            at_gA = np.isclose(points["gammaA"], gA) & np.isfinite(points["K"][:, k])
            for sym, marker in ((False, "o"), (True, "x")):
                sel = at_gA & (points["symmetric"] == sym)
                for weak in (False, True):
                    s2 = sel & (points["weak"][:, k] == weak)
                    ax.plot(points["zeta"][s2], points["K"][s2, k], marker, ms=4, color=color,
                            mfc="none" if weak or sym else color, ls="none")  # fmt: skip
        zeta_axis(ax, zeta_max)
        ax.set_title(name)
    axes[0].legend(title=r"$\gamma_A$", ncol=2)
    return fig


def plot_validation_paths(comparisons: list[TrajectoryComparison], pairs: list[BeatPair], indices):
    """Paths of the plant and both averaged models for the held-out patterns ``indices`` (four,
    2 x 2 panels) of :func:`fishlab.scaling.compare_trajectories` results and their ``pairs``."""
    from fishlab.viz.style import COLORS, new_figure

    fig, axes = new_figure("tall", 2, 2)
    for ax, idx in zip(axes.flat, indices, strict=True):
        cmp, p = comparisons[idx], pairs[idx]
        ax.plot(cmp.plant[:, 0], cmp.plant[:, 1], color=COLORS["plant"], lw=3, alpha=0.5, label="plant (7)")
        ax.plot(cmp.unit[:, 0], cmp.unit[:, 1], color=COLORS["averaged"], ls="--", label="averaged, K = 1")
        ax.plot(cmp.identified[:, 0], cmp.identified[:, 1], color=COLORS["identified"],
                label="averaged, ident.")  # fmt: skip
        ax.plot(0, 0, "o", color="k", ms=4)
        zeta = p.right.zeta if not p.right.still else p.left.zeta
        ax.set_title(rf"$\gamma_{{AR}}={math.degrees(p.right.gammaA):.1f}^\circ$, "
                     rf"$\gamma_{{AL}}={math.degrees(p.left.gammaA):.1f}^\circ$, $\zeta={zeta:g}$",
                     fontsize=9)  # fmt: skip
        ax.set_xlabel("X (m)")
        ax.set_ylabel("Y (m)")
        ax.set_aspect("equal", adjustable="datalim")
    axes[0, 0].legend(fontsize=7)
    return fig


def plot_validation_errors(comparisons: list[TrajectoryComparison], duration: float):
    """RMS position error over ``duration`` s of the K = 1 and the identified averaged model for
    every held-out pattern (bars)."""
    from fishlab.viz.style import COLORS, new_figure

    fig, ax = new_figure("single")
    idx = np.arange(len(comparisons))
    ax.bar(idx - 0.2, [c.rms_unit for c in comparisons], 0.4, color=COLORS["averaged"], label="K = 1")
    ax.bar(idx + 0.2, [c.rms_identified for c in comparisons], 0.4, color=COLORS["identified"],
           label="ident. K")  # fmt: skip
    ax.set_xticks(idx)
    ax.set_xlabel("held-out pattern")
    ax.set_ylabel(f"RMS position error over {duration:g} s (m)")
    ax.legend()
    return fig


def plot_bias_sensitivity(scalings: dict, gamma_A: float, zeta_min: float, zeta_max: float):
    """``K(gamma_A, zeta)`` of scalings identified at several biases ``{gamma_0 in deg: scaling}``,
    one panel per component, at the amplitude ``gamma_A`` (rad)."""
    from fishlab.viz.style import COLORS, new_figure

    zeta_line = np.geomspace(zeta_min, zeta_max, 200)
    fig, axes = new_figure("double", 1, 3)
    roles = ("backstepping", "identified", "pid", "averaged", "reference")
    for k, (ax, name) in enumerate(zip(axes, COMPONENTS, strict=True)):
        for (g0, scaling), role in zip(scalings.items(), roles, strict=False):
            ax.plot(zeta_line, scaling.values(gamma_A, zeta_line)[k], color=COLORS[role],
                    label=rf"$\gamma_0 = {g0:g}^\circ$")  # fmt: skip
        zeta_axis(ax, zeta_max)
        ax.set_title(rf"{name} at $\gamma_A = {math.degrees(gamma_A):g}^\circ$")
    axes[0].legend()
    return fig
