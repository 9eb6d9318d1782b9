"""Fig. 2 of the paper (the dual-loop control scheme) and the other figures of notebook 04.

Outer loop (green dashed): tracking error (14), backstepping nominal inputs (36) and the auxiliary
system (23) fed by the input mismatch ``u - v``. Inner loop (red dash-dotted): the fin-parameter
optimisation (39) and the scaled averaged fin forces (11)-(13), (19)-(21) giving the realised
inputs ``u``. The robot's pose is measured by the camera and its velocities estimated by the
observer. The feedback is sampled once per fin beat: at each beat start the controllers get the
observer's estimates averaged over the last beat (the state of the averaged model (10); the
default loop, docs/design.md, decision 7), and the command they return drives the next beat.
"""

from __future__ import annotations

import numpy as np
from matplotlib.patches import FancyBboxPatch, Rectangle

from fishlab.viz.style import COLORS, new_figure

__all__ = ["ADDED_BLOCKS", "BLOCKS", "draw_dual_loop", "plot_errors", "plot_inputs", "plot_attainable"]

_ERROR_LABELS = ("$X_e$ (m)", "$Y_e$ (m)", "$\\psi_e$ (deg)")
_INPUT_LABELS = ("$u_1$ (m/s$^2$)", "$u_2$ (m/s$^2$)", "$u_3$ (rad/s$^2$)")

#: Block name -> (centre x, centre y, width, height, label), in the diagram's data units.
BLOCKS: dict[str, tuple[float, float, float, float, str]] = {
    "reference": (0.9, 4.6, 1.4, 0.9, "Reference\n$(X_r, Y_r, \\psi_r)$\n$V_r, \\bar\\psi_r, \\omega_r$"),
    "error": (3.0, 4.6, 1.5, 0.9, "Tracking error\n(14)-(15)\n$(X_e, Y_e, \\psi_e)$"),
    "backstepping": (5.4, 4.6, 1.9, 0.9, "Backstepping\nnominal inputs (36)\n$v = M^{-1}\\Gamma$"),
    "auxiliary": (5.4, 2.9, 1.9, 0.9, "Auxiliary system (23)\n$\\lambda_1, \\ldots, \\lambda_6$"),
    "optimiser": (8.3, 4.6, 1.9, 0.9, "Fin-parameter\noptimisation (39)\n"
                  "$\\min\\, J(\\gamma_{AR},\\gamma_{AL},\\zeta_f)$"),
    "forces": (8.3, 2.9, 1.9, 0.9, "Averaged fin forces\n(11)-(13), (19)-(21)\n$u = (u_1, u_2, u_3)$"),
    "fish": (11.3, 4.6, 1.6, 0.9, "Robotic fish\n(7) / plant"),
    "sensing": (11.3, 1.2, 1.6, 0.9, "Camera +\nhigh-gain observer"),
    "beat_average": (7.75, 1.2, 3.3, 0.9, "Beat average, once per fin beat:\nthe estimates averaged over\n"
                     "the last beat, at each beat start"),
}
#: The blocks of this reproduction's loop that the paper's Fig. 2 does not draw (highlighted).
ADDED_BLOCKS = ("beat_average",)


def _edge(name: str, side: str, offset: float = 0.0) -> tuple[float, float]:
    x, y, w, h, _ = BLOCKS[name]
    return {
        "left": (x - w / 2, y + offset), "right": (x + w / 2, y + offset),
        "top": (x + offset, y + h / 2), "bottom": (x + offset, y - h / 2),
    }[side]  # fmt: skip


def _arrow(ax, start, end, label=None, label_at=None, **kwargs):
    ax.annotate(
        "", xy=end, xytext=start,
        arrowprops=dict(arrowstyle="-|>", lw=1.1, color="0.15", shrinkA=0, shrinkB=0, **kwargs),
    )  # fmt: skip
    if label:
        lx, ly = label_at if label_at else ((start[0] + end[0]) / 2, (start[1] + end[1]) / 2 + 0.17)
        ax.text(lx, ly, label, ha="center", va="bottom", fontsize=8)


def _path(ax, points, label=None, label_at=None):
    """A polyline with an arrowhead on its last segment."""
    xs, ys = zip(*points, strict=True)
    ax.plot(xs[:-1], ys[:-1], color="0.15", lw=1.1)
    _arrow(ax, points[-2], points[-1])
    if label:
        ax.text(*label_at, label, ha="center", va="bottom", fontsize=8)


def draw_dual_loop(ax=None):
    """Draw Fig. 2 (dual-loop control scheme). Returns ``(fig, ax)``.

    ``ax``: an existing axes to draw in, else a new double-column figure.
    """
    if ax is None:
        fig, ax = new_figure("double")
    else:
        fig = ax.figure
    for name, (x, y, w, h, label) in BLOCKS.items():
        added = name in ADDED_BLOCKS
        box = FancyBboxPatch((x - w / 2, y - h / 2), w, h, boxstyle="round,pad=0.04",
                             fc="#fff2cc" if added else "white", ec=COLORS["averaged"] if added else "0.2",
                             lw=1.6 if added else 1.0)  # fmt: skip
        ax.add_patch(box)
        ax.text(x, y, label, ha="center", va="center", fontsize=7.5)
    # loop enclosures (as in the paper: green dashed outer, red dash-dotted inner)
    ax.add_patch(Rectangle((2.05, 2.2), 4.6, 3.2, fill=False, ls="--", lw=1.4, ec=COLORS["reference"]))
    ax.text(2.15, 5.45, "outer loop: backstepping trajectory tracking", color=COLORS["reference"],
            fontsize=8, va="bottom")  # fmt: skip
    ax.add_patch(Rectangle((7.1, 2.2), 2.4, 3.2, fill=False, ls="-.", lw=1.4, ec=COLORS["pid"]))
    ax.text(7.15, 5.45, "inner loop: fin parameters", color=COLORS["pid"], fontsize=8, va="bottom")
    # signal flow
    _arrow(ax, _edge("reference", "right"), _edge("error", "left"))
    _arrow(ax, _edge("error", "right"), _edge("backstepping", "left"), "$e_\\chi$")
    _arrow(ax, _edge("backstepping", "right"), _edge("optimiser", "left"), "$v$")
    _arrow(ax, _edge("optimiser", "right"), _edge("fish", "left"), "$\\gamma_{AR}, \\gamma_{AL}, \\zeta_f$",
           label_at=(10.0, 4.7))  # fmt: skip
    _arrow(ax, _edge("optimiser", "bottom"), _edge("forces", "top"))
    _arrow(ax, _edge("auxiliary", "top"), _edge("backstepping", "bottom"), "$\\lambda$", label_at=(5.6, 3.55))
    # u - v into the auxiliary system: u from the forces block, v tapped from the v arrow
    _path(ax, [_edge("forces", "left", 0.15), _edge("auxiliary", "right", 0.15)], "$u$", (6.6, 3.08))
    _path(ax, [(6.85, 4.6), (6.85, 2.6), _edge("auxiliary", "right", -0.3)], "$v$", (7.0, 3.6))
    # feedback: the observer's estimates at the camera's rate, averaged over each beat and sampled at
    # the beat starts, to the error and the backstepping law
    _arrow(ax, _edge("fish", "bottom"), _edge("sensing", "top"), "$X, Y, \\psi$\n(camera)",
           label_at=(11.85, 2.7))  # fmt: skip
    _arrow(ax, _edge("sensing", "left"), _edge("beat_average", "right"), "every\nframe",
           label_at=(9.97, 1.3))  # fmt: skip
    _path(ax, [_edge("beat_average", "left"), (3.0, 1.2), _edge("error", "bottom")])
    ax.text(4.55, 1.08, "beat means of $(X, Y, \\psi)$,\n$(v_{cx}, v_{cy}, \\omega_z)$; $t_s = T_p$",
            ha="center", va="top", fontsize=8)  # fmt: skip
    _path(ax, [(4.0, 1.2), (4.0, 4.35), _edge("backstepping", "left", -0.25)])
    ax.plot([4.0], [1.2], "o", ms=3, color="0.15")
    ax.text(0.1, 0.3, "Highlighted: not in the paper's Fig. 2; this reproduction's default loop "
            "(docs/design.md, decision 7)", fontsize=7.5, color=COLORS["averaged"], va="center")  # fmt: skip
    ax.set_xlim(0.0, 12.3)
    ax.set_ylim(0.15, 5.8)
    ax.set_aspect("equal")
    ax.axis("off")
    return fig, ax


def plot_errors(axes, t, errors, label=None, **kwargs):
    """Plot ``(X_e, Y_e, psi_e)`` (m, m, rad; shape (n, 3)) against ``t`` (s) on three axes,
    heading in degrees."""
    errors = np.asarray(errors, dtype=float)
    for k, ax in enumerate(axes):
        scale = 180.0 / np.pi if k == 2 else 1.0
        ax.plot(t, scale * errors[:, k], label=label if k == 0 else None, **kwargs)
        ax.set_ylabel(_ERROR_LABELS[k])
    axes[-1].set_xlabel("t (s)")


def plot_inputs(axes, t, v, u, attainable, outside=None):
    """Nominal ``v`` (dashed) and realised ``u`` (solid) inputs, shape (n, 3), against ``t`` (s);
    ``outside`` (bool, (n,)) marks the samples whose ``v`` the fins could not realise. The axes
    are scaled to the signals; the attainable range of each component (from ``attainable``,
    (m, 3)) is written in the panel."""
    lo, hi = np.min(attainable, axis=0), np.max(attainable, axis=0)
    for k, ax in enumerate(axes):
        note = f"attainable: [{lo[k]:.3g}, {hi[k]:.3g}]"
        ax.text(0.01, 0.95, note, transform=ax.transAxes, va="top", fontsize=7)
        ax.plot(t, v[:, k], "--", color=COLORS["backstepping"], label="nominal $v$" if k == 0 else None)
        ax.plot(t, u[:, k], color=COLORS["averaged"], lw=1.0, label="realised $u$" if k == 0 else None)
        if outside is not None and np.any(outside):
            ax.plot(t[outside], v[outside, k], ".", ms=3, color=COLORS["pid"],
                    label="$v$ not realised" if k == 0 else None)  # fmt: skip
        ax.set_ylabel(_INPUT_LABELS[k])
    axes[-1].set_xlabel("t (s)")


def plot_attainable(axes, attainable, v=None, outside=None):
    """Projections ``(u1, u2)``, ``(u1, u3)``, ``(u2, u3)`` of the attainable set (n, 3), with the
    requested ``v`` (n, 3) on top (red where ``outside``)."""
    pairs = ((0, 1), (0, 2), (1, 2))
    for ax, (i, j) in zip(axes, pairs, strict=True):
        ax.plot(attainable[:, i], attainable[:, j], ".", ms=1.5, color="0.6", label="attainable")
        if v is not None:
            inside = np.ones(len(v), bool) if outside is None else ~outside
            if outside is not None and np.any(outside):
                red = COLORS["pid"]
                ax.plot(v[outside, i], v[outside, j], ".", ms=3, color=red, label="$v$ not realised")
            ax.plot(v[inside, i], v[inside, j], ".", ms=3, color=COLORS["backstepping"], label="$v$ realised")
        ax.set_xlabel(_INPUT_LABELS[i])
        ax.set_ylabel(_INPUT_LABELS[j])
