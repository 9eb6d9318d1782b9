"""Figures of notebook 05 (the PID baseline of section IV-B): loop responses, step responses,
the heading limit cycle and straight-line runs on the averaged model.

May import: the core, :mod:`fishlab.control` and :mod:`fishlab.viz.style`.
"""

from __future__ import annotations

import math

import numpy as np

from fishlab.control.pid_analysis import LimitCycle, StraightRun, closed_loop_poles

__all__ = ["plot_limit_cycle", "plot_loop_responses", "plot_step_responses", "plot_straight_runs"]


def plot_loop_responses(loops: dict, ts: float = 1.0, n: int = 400):
    """Magnitude and phase of discrete loop transfer functions ``{label: (L, role)}`` (``role`` a
    :data:`fishlab.viz.style.COLORS` key) up to the Nyquist frequency ``pi / ts`` (rad/s)."""
    from fishlab.viz.style import COLORS, new_figure

    w = np.logspace(-3, math.log10(math.pi / ts), n)
    fig, (ax_mag, ax_ph) = new_figure("double", 1, 2)
    for label, (L, role) in loops.items():
        resp = np.array([complex(np.squeeze(L(np.exp(1j * wk * ts)))) for wk in w])
        ax_mag.loglog(w, np.abs(resp), color=COLORS[role], label=label)
        ax_ph.semilogx(w, np.degrees(np.unwrap(np.angle(resp))), color=COLORS[role], label=label)
    ax_mag.axhline(1.0, color="k", lw=0.8)
    ax_ph.axhline(-180.0, color="k", lw=0.8)
    ax_mag.set(xlabel="$\\omega$ (rad/s)", ylabel="$|L(e^{j\\omega t_s})|$", title="loop gain (paper's PID)")
    ax_ph.set(xlabel="$\\omega$ (rad/s)", ylabel="phase (deg)", title="loop phase")
    ax_mag.legend()
    return fig


def plot_step_responses(panels: dict, duration: float, clip: float = 3.0):
    """Closed-loop unit-step responses ``L / (1 + L)`` of discrete loops, one panel per
    ``{title: (ylabel, [(L, label, role), ...])}``, sampled at the loops' ``dt`` for
    ``duration`` s; outputs clipped to ``+-clip``. Returns ``fig, spectral radii`` (one list of
    closed-loop pole radii per panel)."""
    import control

    from fishlab.viz.style import COLORS, new_figure

    fig, axes = new_figure("double", 1, len(panels))
    axes = np.atleast_1d(axes)
    radii = []
    for ax, (title, (ylabel, loops)) in zip(axes, panels.items(), strict=True):
        radii.append([])
        for L, label, role in loops:
            T = np.arange(0.0, duration + 1e-9, L.dt)
            resp = control.step_response(control.feedback(L, 1), T=T)
            y = np.clip(np.squeeze(resp.outputs), -clip, clip)
            ax.step(resp.time, y, where="post", color=COLORS[role], label=label)
            radii[-1].append(float(np.abs(closed_loop_poles(L)).max()))
        ax.set(xlabel="t (s)", ylabel=ylabel, title=title)
        ax.legend()
    return fig, radii


def plot_limit_cycle(cycle: LimitCycle):
    """The yaw rate of :func:`fishlab.control.pid_analysis.limit_cycle`'s run with the
    describing function's predicted amplitude."""
    from fishlab.viz.style import COLORS, new_figure

    fig, ax = new_figure("single")
    traj = cycle.trajectory
    ax.plot(traj.t, traj.x[:, 5], color=COLORS["pid"], label="$\\omega_z$, averaged model + PID")
    for sgn in (1, -1):
        ax.axhline(sgn * cycle.predicted, color="k", ls="--", lw=0.8,
                   label="describing function" if sgn > 0 else None)  # fmt: skip
    ax.set(xlabel="t (s)", ylabel="$\\omega_z$ (rad/s)", title="heading limit cycle (paper's gains)")
    ax.legend()
    return fig


def plot_straight_runs(runs: dict[str, StraightRun]):
    """Paths of up to three :func:`fishlab.control.pid_analysis.straight_line_run` results and
    their position errors (2 x 2 panels)."""
    from fishlab.viz.style import COLORS, new_figure

    if not 1 <= len(runs) <= 3:
        raise ValueError("plot_straight_runs: give one to three runs")
    fig, axes = new_figure("tall", 2, 2)
    for ax, (name, run) in zip(axes.flat, runs.items(), strict=False):
        pose = run.reference.pose(run.times)
        x = run.trajectory.x
        ax.plot(pose[:, 0], pose[:, 1], color=COLORS["reference"], label="reference")
        ax.plot(x[:, 0], x[:, 1], color=COLORS["pid"], label="PID")
        ax.plot(x[0, 0], x[0, 1], "D", color=COLORS["pid"], ms=5)
        ax.set(xlabel="X (m)", ylabel="Y (m)", title=name, aspect="equal")
    ax = axes.flat[3]
    for (name, run), ls in zip(runs.items(), ("-", ":", "--"), strict=False):
        ax.plot(run.times, run.position_error, ls=ls, color=COLORS["pid"], label=name)
    ax.set(xlabel="t (s)", ylabel="position error (m)", title="position error")
    ax.legend()
    axes.flat[0].legend()
    return fig
