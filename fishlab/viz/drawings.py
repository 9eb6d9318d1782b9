"""Figures of notebook 01: Fig. 1 of the paper drawn from the parameters, the fin-force
explorer, the truncation-error maps and the plant-vs-averaged sweeps.

Frames follow docs/design.md, decision 2: body x forward, y to the left; the right fin pivots at
``(0, -C_p)`` with span ``(cos g, -sin g)``, the left fin mirrors it. Lengths are drawn in cm.
"""

from __future__ import annotations

import math

import numpy as np
from matplotlib.patches import Rectangle

from fishlab.fins import averaged_fin_forces, fin_angle, fin_rate, side_sign
from fishlab.params import FinBeat, RobotParams
from fishlab.viz.style import COLORS, new_figure

__all__ = [
    "body_outline",
    "draw_robot_geometry",
    "draw_fin_side_view",
    "draw_fin_forces",
    "figure1",
    "plot_beat_and_forces",
    "plot_truncation_maps",
    "plot_plant_sweep",
]

_CM = 100.0  # drawing unit: cm
_FIN = {"right": COLORS["pid"], "left": COLORS["backstepping"]}


def body_outline(robot: RobotParams, n: int = 200) -> np.ndarray:
    """Top-view outline of the body in m, shape ``(2n, 2)``, closed.

    A streamlined shape of length ``body_length`` whose half-width is ``C_p`` at the pivots
    (x = 0): an elliptic nose over the front 40 % and a parabolic taper to a narrow tail.
    """
    L, h = robot.body_length, robot.fin_offset
    nose, tail = 0.4 * L, 0.6 * L
    x = np.linspace(-tail, nose, n)
    front = x >= 0
    half = np.empty_like(x)
    half[front] = h * np.sqrt(np.clip(1.0 - (x[front] / nose) ** 2, 0.0, None))
    half[~front] = h * (1.0 - 0.85 * (x[~front] / tail) ** 2)
    upper = np.column_stack([x, half])[::-1]
    lower = np.column_stack([x, -half])
    return np.vstack([upper, lower, upper[:1]])


def _fin_segment(robot: RobotParams, gamma: float, side: str):
    sig = side_sign(side)
    pivot = np.array([0.0, sig * robot.fin_offset])
    tip = pivot + robot.fin_span * np.array([math.cos(gamma), sig * math.sin(gamma)])
    return pivot, tip


def _angle_arc(ax, centre, radius, gamma, sig, color, label):
    theta = np.linspace(0.0, gamma, 40)
    ax.plot(centre[0] + radius * np.cos(theta), centre[1] + sig * radius * np.sin(theta), color=color, lw=0.9)
    mid = 0.5 * gamma
    ax.text(
        centre[0] + 1.35 * radius * math.cos(mid),
        centre[1] + sig * 1.35 * radius * math.sin(mid),
        label,
        color=color,
        ha="center",
        va="center",
    )


def _arrow(ax, start, vec, color, label=None, offset=(0.0, 0.0), **kw):
    ax.annotate(
        "",
        xy=(start[0] + vec[0], start[1] + vec[1]),
        xytext=(start[0], start[1]),
        arrowprops={"arrowstyle": "-|>", "color": color, "lw": 1.3, "shrinkA": 0, "shrinkB": 0, **kw},
    )
    if label:
        ax.text(
            start[0] + vec[0] + offset[0],
            start[1] + vec[1] + offset[1],
            label,
            color=color,
            ha="center",
            va="center",
        )


def _fit_limits(ax, point_sets, margin: float):
    """Equal-aspect limits enclosing every point (annotations do not autoscale)."""
    pts = np.vstack([np.atleast_2d(np.asarray(p, dtype=float)) for p in point_sets])
    lo, hi = pts.min(axis=0) - margin, pts.max(axis=0) + margin
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")


def draw_robot_geometry(robot: RobotParams, gamma_R: float, gamma_L: float, ax=None):
    """Fig. 1(a): top view of the robot with both fins at ``gamma_R``, ``gamma_L`` (rad).

    Body outline from ``body_length`` and ``C_p``, pivots ``A_0R = (0, -C_p)`` and
    ``A_0L = (0, C_p)``, fins of span ``S_p``, body axes (x forward, y left), in cm.
    Returns the axes.
    """
    for name, g in (("gamma_R", gamma_R), ("gamma_L", gamma_L)):
        if not (math.isfinite(g) and 0.0 <= g <= math.pi):
            raise ValueError(f"draw_robot_geometry: {name} = {g!r} rad must be in [0, pi]")
    if ax is None:
        _, ax = new_figure("single")
    outline = body_outline(robot) * _CM
    ax.fill(outline[:, 0], outline[:, 1], color="#d9e6f2", ec="#34495e", lw=1.2, zorder=1)
    axis_x, axis_y = 0.55 * robot.body_length * _CM, 2.0 * robot.fin_offset * _CM
    _arrow(ax, (0, 0), (axis_x, 0), "k", r"$\hat{x}$", offset=(0.6, -0.6))
    _arrow(ax, (0, 0), (0, axis_y), "k", r"$\hat{y}$", offset=(-0.7, 0.3))
    points = [outline, [[axis_x + 1.0, 0.0], [0.0, axis_y + 0.8]]]
    ax.plot(0, 0, "ko", ms=4, zorder=4)
    ax.text(-0.5, -0.5, "CoM", ha="right", va="top", fontsize=8)
    for side, gamma, label in (("right", gamma_R, "R"), ("left", gamma_L, "L")):
        pivot, tip = (v * _CM for v in _fin_segment(robot, gamma, side))
        color = _FIN[side]
        ax.plot([pivot[0], tip[0]], [pivot[1], tip[1]], color=color, lw=4, solid_capstyle="round", zorder=3)
        points.append([tip])
        ax.plot(*pivot, "o", color="k", ms=4, zorder=5)
        sig = side_sign(side)
        ax.plot(
            [pivot[0], pivot[0] + 0.45 * robot.fin_span * _CM], [pivot[1]] * 2, color="0.5", lw=0.8, ls=":"
        )
        _angle_arc(ax, pivot, 0.3 * robot.fin_span * _CM, gamma, sig, color, rf"$\gamma_{label}$")
        ax.text(
            pivot[0] - 0.6, pivot[1] + sig * 0.9, rf"$A_{{0{label}}}$", ha="right", va="center", fontsize=8
        )
    cp = robot.fin_offset * _CM
    ax.annotate(
        "",
        xy=(-0.35 * robot.body_length * _CM, -cp),
        xytext=(-0.35 * robot.body_length * _CM, 0),
        arrowprops={"arrowstyle": "<->", "lw": 0.8},
    )
    ax.text(-0.35 * robot.body_length * _CM - 0.4, -0.5 * cp, "$C_p$", ha="right", va="center", fontsize=8)
    _fit_limits(ax, points, margin=1.5)
    ax.set_xlabel("x (cm)")
    ax.set_ylabel("y (cm)")
    ax.set_title("(a) top view, body frame")
    return ax


def draw_fin_side_view(robot: RobotParams, ax=None):
    """Fig. 1(b): the right fin seen from the side, a rigid rectangle of span ``S_p`` and height
    (chord) ``D_p`` rotating about the vertical axis through its pivot ``A_0R``, with a span
    element ``dr`` at ``r`` and the fin's centre of mass at ``S_p / 2`` (the point whose
    acceleration gives its inertial reaction, ``m_p``). In cm. Returns the axes."""
    if ax is None:
        _, ax = new_figure("single")
    S, D = robot.fin_span * _CM, robot.fin_chord * _CM
    ax.add_patch(Rectangle((0.0, -D / 2), S, D, fc=_FIN["right"], ec="k", lw=1.0, alpha=0.35))
    r, dr = 0.62 * S, 0.08 * S
    ax.add_patch(Rectangle((r, -D / 2), dr, D, fc=_FIN["right"], ec="k", lw=0.6, alpha=0.8))
    ax.text(r + dr / 2, D / 2 + 0.15 * D, "span element\n$dr$ at $r$", ha="center", va="bottom", fontsize=8)
    ax.plot([0.0, 0.0], [-0.85 * D, 0.85 * D], color="k", lw=0.9, ls="-.")
    ax.text(-0.04 * S, 0.0, r"rotation axis $\hat z$ through $A_{0R}$", ha="right", va="center", fontsize=8,
            rotation=90)  # fmt: skip
    ax.plot(0.0, 0.0, "ko", ms=4)
    ax.plot(S / 2, 0.0, "k+", ms=9, mew=1.4)
    ax.text(S / 2, -0.12 * D, "$m_p$ at $S_p/2$", ha="center", va="top", fontsize=8)
    ax.annotate("", xy=(S, -0.72 * D), xytext=(0.0, -0.72 * D), arrowprops={"arrowstyle": "<->", "lw": 0.8})
    ax.text(S / 2, -0.76 * D, f"$S_p$ = {S:.1f} cm", ha="center", va="top", fontsize=8)
    ax.annotate("", xy=(S + 0.12 * S, D / 2), xytext=(S + 0.12 * S, -D / 2),
                arrowprops={"arrowstyle": "<->", "lw": 0.8})  # fmt: skip
    ax.text(S + 0.16 * S, 0.0, f"$D_p$\n= {D:.1f} cm", ha="left", va="center", fontsize=8)
    ax.set_xlim(-0.3 * S, 1.5 * S)
    ax.set_ylim(-1.15 * D, 1.25 * D)
    ax.set_aspect("equal")
    ax.set_xlabel("r along the span (cm)")
    ax.set_ylabel("z (cm)")
    ax.set_title("(b) right fin, side view")
    return ax


def draw_fin_forces(robot: RobotParams, gamma: float, ax=None, side: str = "right"):
    """Fig. 1(c): one fin at angle ``gamma`` (rad) in its power stroke (``gdot > 0``).

    Shows the angle to the body x axis, the normal ``n = (sin g, -sigma cos g)``, the span
    elements' velocity ``-r gdot n`` and the water's reaction on the body along ``+n``
    (``(1/6) rho lambda D_p S_p^3 gdot^2 n``) with its x and y components. Returns the axes.
    """
    if not (math.isfinite(gamma) and 0.0 < gamma < math.pi):
        raise ValueError(f"draw_fin_forces: gamma = {gamma!r} rad must be in (0, pi)")
    if ax is None:
        _, ax = new_figure("single")
    sig = side_sign(side)
    pivot, tip = (v * _CM for v in _fin_segment(robot, gamma, side))
    S = robot.fin_span * _CM
    n = np.array([math.sin(gamma), -sig * math.cos(gamma)])
    ax.plot([pivot[0] - 0.25 * S, pivot[0] + 1.1 * S], [pivot[1]] * 2, color="0.5", lw=0.8, ls=":")
    ax.text(pivot[0] + 1.12 * S, pivot[1], r"$\hat{x}$", va="center", fontsize=9)
    ax.plot([pivot[0], tip[0]], [pivot[1], tip[1]], color=_FIN[side], lw=5, solid_capstyle="round")
    ax.plot(*pivot, "ko", ms=5)
    ax.text(
        pivot[0] - 0.3,
        pivot[1] + 0.3,
        r"$A_{0R}$" if side == "right" else r"$A_{0L}$",
        ha="right",
        fontsize=9,
    )
    _angle_arc(ax, pivot, 0.35 * S, gamma, sig, "k", r"$\gamma$")
    mid = pivot + 0.6 * (tip - pivot)
    _arrow(ax, mid, -0.45 * S * n, "0.35", r"$-r\dot\gamma\,n$ (fin)", offset=(0.0, -0.5 * sig), ls="--")
    F = 0.75 * S * n
    _arrow(ax, pivot, F, COLORS["averaged"], r"$F_n\,n$", offset=(0.4, 0.4))
    _arrow(ax, pivot, (F[0], 0.0), COLORS["plant"], "$F_x$", offset=(0.6, -0.4 * sig), lw=0.9)
    _arrow(ax, pivot, (0.0, F[1]), COLORS["plant"], "$F_y$", offset=(-0.7, 0.0), lw=0.9)
    _arrow(ax, tip, 0.2 * S * n, COLORS["identified"], "$n$", offset=(0.3, 0.3))
    _fit_limits(
        ax,
        [[pivot, tip, pivot + F, tip + 0.2 * S * n, mid - 0.45 * S * n, pivot + np.array([1.2 * S, 0.0])]],
        margin=1.0,
    )
    ax.set_xlabel("x (cm)")
    ax.set_ylabel("y (cm)")
    ax.set_title(rf"(c) {side} fin, power stroke, $\gamma$ = {math.degrees(gamma):.0f}°")
    return ax


def figure1(robot: RobotParams, gamma_R: float, gamma_L: float, gamma_fin: float):
    """Fig. 1 (a), (b) and (c) side by side (double-column size), as in the paper: the top view
    (:func:`draw_robot_geometry`), the fin's side view (:func:`draw_fin_side_view`) and one fin's
    forces (:func:`draw_fin_forces`). Returns ``(fig, (ax_a, ax_b, ax_c))``."""
    fig, axes = new_figure("double", 1, 3, gridspec_kw={"width_ratios": [1.45, 1.0, 0.95]})
    draw_robot_geometry(robot, gamma_R, gamma_L, ax=axes[0])
    draw_fin_side_view(robot, ax=axes[1])
    draw_fin_forces(robot, gamma_fin, ax=axes[2])
    return fig, axes


def plot_beat_and_forces(beat: FinBeat, robot: RobotParams, axes=None, n: int = 400,
                         return_averages: bool = False):  # fmt: skip
    """Explorer panels: fin angle over one beat (eq. 9), the reduced reaction, its averages.

    ``axes`` (three; default a new double-width figure): (a) ``gamma(t)`` in degrees; (b) the
    instantaneous reduced blade-element reaction ``(1/6) rho lambda D_p S_p^3 gdot|gdot|
    (sin g, cos g)`` divided by ``m1, m2`` (m/s^2), with the exact cycle averages dotted;
    (c) the cycle averages side by side: truncated (11)/(12) (hatched) and exact Bessel form
    (solid, darker), labelled with their relative difference (the two are often within a few
    per cent, so lines drawn over (b) would lie on top of each other).

    Returns the axes, or with ``return_averages`` a dict ``{"truncated": (3,), "exact": (3,)}``
    of the right fin's averages (m/s^2, m/s^2, rad/s^2).
    """
    if axes is None:
        _, axes = new_figure("double", 1, 3)
    if len(axes) != 3:
        raise ValueError("plot_beat_and_forces: needs three axes (angle, reaction, averages)")
    t = np.linspace(0.0, beat.period, n)
    g, gd = fin_angle(t, beat), fin_rate(t, beat)
    ax0, ax1, ax2 = axes
    ax0.plot(t, np.degrees(g), color=_FIN["right"])
    ax0.axvline(beat.power_time, color="0.5", lw=0.8, ls=":", label="power | recovery")
    ax0.set_xlabel("t (s)")
    ax0.set_ylabel(r"$\gamma$ (deg)")
    ax0.set_title(
        rf"(a) eq. (9): $\gamma_0$={math.degrees(beat.gamma0):.0f}°, "
        rf"$\gamma_A$={math.degrees(beat.gammaA):.0f}°, $\zeta$={beat.zeta:.2f}", fontsize=9
    )
    ax0.legend(loc="lower right")
    k = robot.water_density * robot.normal_force_coef * robot.fin_chord * robot.fin_span**3 / 6.0
    trunc = averaged_fin_forces(beat, robot, "right", exact=False)
    exact = averaged_fin_forces(beat, robot, "right", exact=True)
    shades = (("C0", "#0b3d66"), ("C2", "#145214"))  # (instantaneous/truncated, exact)
    ticks = []
    for j, (label, eq, comp, mass) in enumerate(
        (("$f_x/m_1$", "(11)", np.sin(g), robot.m1), ("$f_y/m_2$", "(12)", np.cos(g), robot.m2))
    ):
        light, dark = shades[j]
        ax1.plot(t, k * gd * np.abs(gd) * comp / mass, color=light, lw=1.2, label=label)
        ax1.axhline(exact[j], color=dark, ls=":", lw=1.4, label=f"{label} exact mean")
        diff = (trunc[j] - exact[j]) / abs(exact[j]) if exact[j] != 0 else math.inf
        ax2.bar(3 * j, trunc[j], color=light, hatch="//", ec="white",
                label="truncated (11), (12)" if j == 0 else None)
        ax2.bar(3 * j + 1, exact[j], color=dark, label="exact (Bessel $J_1$)" if j == 0 else None)
        ax2.annotate(f"{100 * diff:+.1f} %", (3 * j + 0.5, max(trunc[j], exact[j], 0.0)), ha="center",
                     va="bottom", fontsize=7, xytext=(0, 2), textcoords="offset points")  # fmt: skip
        ticks.append(f"{label}\n{eq} | exact")
    ax1.set_xlabel("t (s)")
    ax1.set_ylabel(r"reaction (m/s$^2$)")
    ax1.set_title("(b) right fin: instantaneous reaction", fontsize=9)
    ax1.legend(loc="upper right", fontsize=6)
    ax2.axhline(0.0, color="k", lw=0.6)
    ax2.set_xticks([0.5, 3.5], ticks)
    ax2.set_ylabel(r"cycle average (m/s$^2$)")
    ax2.set_title("(c) averages: truncated vs exact", fontsize=9)
    lo, hi = min(0.0, *trunc[:2], *exact[:2]), max(0.0, *trunc[:2], *exact[:2])
    ax2.set_ylim(lo * 1.3, hi * 1.3 + 0.15 * (hi - lo))
    ax2.grid(axis="x", visible=False)
    ax2.legend(loc="best", fontsize=6)
    if return_averages:
        return {"truncated": np.asarray(trunc, float), "exact": np.asarray(exact, float)}
    return axes


def plot_truncation_maps(fig, axes, gamma0, gammaA, errors: dict):
    """Heat maps of relative errors (percent) over ``gamma0 x gammaA`` (rad grids, 2-D).

    ``errors`` maps a panel title to an array of relative errors shaped like the grids.
    """
    for ax, (title, err) in zip(np.ravel(axes), errors.items(), strict=True):
        pct = 100.0 * np.asarray(err)
        lim = float(np.max(np.abs(pct)))
        mesh = ax.pcolormesh(
            np.degrees(gamma0), np.degrees(gammaA), pct, cmap="RdBu_r", vmin=-lim, vmax=lim, shading="auto"
        )
        ax.contour(
            np.degrees(gamma0), np.degrees(gammaA), pct, levels=[-10, -1, 1, 10], colors="k", linewidths=0.6
        )
        fig.colorbar(mesh, ax=ax, label="relative error (%)")
        ax.set_xlabel(r"$\gamma_0$ (deg)")
        ax.set_title(title)
    np.ravel(axes)[0].set_ylabel(r"$\gamma_A$ (deg)")
    return axes


def plot_plant_sweep(axes, x, plant, averaged, exact, xlabel: str):
    """Plant cycle averages vs the averaged formulas along a sweep of one body velocity.

    ``plant``, ``averaged``, ``exact``: arrays ``(n, 3)`` of ``(fx/m1, fy/m2, tau/J3)``.
    """
    names = ("$f_x/m_1$ (m/s$^2$)", "$f_y/m_2$ (m/s$^2$)", r"$\tau/J_3$ (rad/s$^2$)")
    for j, ax in enumerate(axes):
        ax.plot(x, plant[:, j], color=COLORS["plant"], label="plant (cycle average)")
        ax.plot(x, averaged[:, j], color=COLORS["averaged"], ls="--", label="(11)-(13)")
        ax.plot(x, exact[:, j], color=COLORS["identified"], ls=":", label="exact reduced")
        ax.axhline(0.0, color="0.6", lw=0.6)
        ax.set_xlabel(xlabel)
        ax.set_ylabel(names[j])
    axes[0].legend(loc="lower left")
    return axes
