"""Figures of the identification (notebook 03): observer trade-off, experiment data, fit.

May import: the core, :mod:`fishlab.identification` and :mod:`fishlab.viz.style`.
"""

from __future__ import annotations

import math

import numpy as np

from fishlab.identification.identify import IdentificationResult
from fishlab.identification.output_error import model_coasting, model_turning_mean
from fishlab.identification.segments import IdentificationSegment
from fishlab.params import RobotParams


def plot_observer_tradeoff(trade: dict, live_epsilon: float):
    """Noise and lag of the HGO and EHGO against epsilon (``trade[extended]`` from
    :func:`fishlab.identification.observer.noise_lag_tradeoff`); surge velocity and yaw rate panels."""
    from fishlab.viz.style import COLORS, new_figure

    fig, axes = new_figure("double", 1, 2)
    panels = ((axes[0], 0, 1e3, r"$v_{c_x}$ (mm/s)"), (axes[1], 2, 1.0, r"$\omega_z$ (rad/s)"))
    for ax, j, scale, label in panels:
        for ext, ls in ((False, "-"), (True, "--")):
            name = "EHGO" if ext else "HGO"
            eps = trade[ext]["epsilon"]
            ax.loglog(eps, scale * trade[ext]["noise"][:, j], ls, color=COLORS["pid"], label=f"{name}: noise")
            ax.loglog(
                eps, scale * trade[ext]["lag"][:, j], ls, color=COLORS["backstepping"], label=f"{name}: lag"
            )
        ax.axvline(live_epsilon, color="0.6", lw=0.8)
        ax.minorticks_off()
        ticks = [e for e in (0.02, 0.05, 0.1, 0.2, 0.5) if eps.min() <= e <= eps.max()]
        ax.set_xticks(ticks, [f"{e:g}" for e in ticks])
        ax.set_xlabel(r"$\varepsilon$ (s)")
        ax.set_ylabel(f"RMS error of {label}")
    axes[0].legend()
    return fig


def plot_experiment(data: dict, estimates, truth, seg: IdentificationSegment):
    """One experiment's surge velocity and yaw rate: two-sided EHGO on camera data vs truth."""
    from fishlab.viz.style import COLORS, new_figure

    win = slice(max(0, seg.turning.start - 60), seg.coast_all.stop)
    tt = np.asarray(data["t"])[win] - seg.t_stop
    fig, axes = new_figure("double", 1, 2)
    for ax, j, scale, label in (
        (axes[0], 3, 1e3, r"$v_{c_x}$ (mm/s)"),
        (axes[1], 5, 1.0, r"$\omega_z$ (rad/s)"),
    ):
        ax.plot(tt, scale * estimates.state[win, j], ".", ms=2, color=COLORS["identified"],
                label="two-sided EHGO, camera")  # fmt: skip
        if truth is not None:
            ax.plot(tt, scale * truth.state[win, j], color=COLORS["plant"], lw=1, label="plant (truth)")
        ax.axvline(0.0, color="0.5", lw=0.8)
        ax.set_xlabel("time from the stop (s)")
        ax.set_ylabel(label)
    axes[0].legend()
    axes[0].set_title(
        f"{seg.side} fin, $\\gamma_A$ = {math.degrees(seg.gamma_A):.0f} deg, $\\zeta$ = {seg.zeta:.2f}"
    )
    return fig


def plot_fit(result: IdentificationResult, data: dict, robot: RobotParams, truth=None, index: int = -1):
    """Stage 2's fit: one coasting path and yaw rate (camera / observer vs identified model,
    truth if given), and every steady-turning mean velocity (observed vs identified model).

    Returns
    -------
    fig, diagnostics
        ``diagnostics``: ``z`` (experiments, 3) turning misfits / standard errors, ``rel`` (3,)
        largest misfit / largest observed mean per component.
    """
    from fishlab.viz.style import COLORS, new_figure

    if result.fit is None:
        raise ValueError("plot_fit: the result has no stage-2 fit (identify(..., refine=True))")
    fit = result.fit
    robot_id = result.robot(robot)
    segments = fit["segments"]
    i = index % len(segments)
    e = segments[i]
    tc = fit["coast_t"][i]
    model = model_coasting(robot_id, e, fit["states"][i], tc)
    y = fit["coast_y"][i]
    fig, axes = new_figure("double", 1, 3)
    ax = axes[0]
    ax.plot(1e3 * (y[:, 0] - y[0, 0]), 1e3 * (y[:, 1] - y[0, 1]), ".", ms=2, color=COLORS["identified"],
            label="camera")  # fmt: skip
    ax.plot(1e3 * (model[:, 0] - y[0, 0]), 1e3 * (model[:, 1] - y[0, 1]), color=COLORS["plant"],
            label="identified model")  # fmt: skip
    ax.set_xlabel("X (mm)")
    ax.set_ylabel("Y (mm)")
    ax.set_title("coasting path")
    ax.legend()
    ax = axes[1]
    rows_c = slice(e.coast_all.start, e.coast_all.stop)
    t_rows = np.asarray(data["t"])[rows_c] - e.t_stop
    ax.plot(
        t_rows, result.estimates.velocity_body[rows_c, 2], ".", ms=2, color=COLORS["identified"], label="EHGO"
    )
    ax.plot(tc - e.t_stop, model[:, 5], color=COLORS["plant"], label="identified model")
    if truth is not None:
        ax.plot(t_rows, truth.velocity_body[rows_c, 2], "--", color=COLORS["reference"], lw=1, label="truth")
    ax.set_xlabel("time from the stop (s)")
    ax.set_ylabel(r"$\omega_z$ (rad/s)")
    ax.legend()
    ax = axes[2]
    pred = np.array(
        [model_turning_mean(robot_id, sg, *tv) for sg, tv in zip(segments, fit["turn_t"], strict=True)]
    )
    obs = fit["turn_mean"]
    for j, (name, mk) in enumerate(
        ((r"$\bar v_{c_x}$", "o"), (r"$\bar v_{c_y}$", "s"), (r"$\bar\omega_z$", "^"))
    ):
        ax.plot(1e3 * obs[:, j], 1e3 * pred[:, j], mk, ms=4, mfc="none", label=name)
    lim = 1e3 * np.abs(np.concatenate([obs, pred])).max() * 1.1
    ax.plot([-lim, lim], [-lim, lim], color="0.6", lw=0.8)
    ax.set_xlabel("observed mean (mm/s, mrad/s)")
    ax.set_ylabel("identified model")
    ax.set_title("steady turning")
    ax.legend()
    diagnostics = {
        "z": (pred - obs) / fit["turn_sem"],
        "rel": np.abs(pred - obs).max(axis=0) / np.abs(obs).max(axis=0),
    }
    return fig, diagnostics
