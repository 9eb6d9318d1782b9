"""The identification protocol simulated on the plant and recorded like a live session.

:func:`simulate_session` runs the experiments of an
:class:`~fishlab.identification.design.IdentificationDesign` back to back in one plant simulation
(single-fin turning to the periodic steady state, then both fins stopped at ``gamma_0``: the
robot coasts), measures the poses with the camera model
(:class:`~fishlab.identification.observer.CameraModel`: 30 Hz, pixel noise, missing frames) and
returns the columns of a session log (:mod:`fishlab.sessionlog`), optionally with the true states.
:func:`write_sample` writes the committed sample log ``data/sample_session/``.

Simulation idealisation: a stopped fin returns to ``gamma_0`` instantly (no load from that
return stroke); the tank walls are ignored.
"""

from __future__ import annotations

import math
from dataclasses import fields
from pathlib import Path

import numpy as np

from fishlab.identification.design import PARAMETERS, IdentificationDesign, design_grid
from fishlab.identification.observer import CameraModel, ObserverParams, PoseObserver, StateEstimates
from fishlab.model import BeatPair, Trajectory, plant_rhs, simulate_plant
from fishlab.params import RobotParams, data_path
from fishlab.sessionlog import FLAGS, SessionLog

__all__ = ["simulate_session", "write_sample"]


def simulate_session(
    robot: RobotParams,
    design: IdentificationDesign | None = None,
    camera: CameraModel | None = None,
    rng: np.random.Generator | None = None,
    observer_params: ObserverParams | None = None,
    grid: list[tuple[str, float, float]] | None = None,
    return_truth: bool = False,
):
    """Simulate the identification protocol on the plant and record it like a live session.

    The experiments run back to back in one continuous plant simulation from rest at the origin
    (the tank walls are ignored). Poses are sampled at the camera rate from the plant's state and
    passed through ``camera.measure``; the logged estimates come from the causal HGO of the live
    loop (``data/observer.toml``); the identification itself re-estimates from the poses.

    Returns
    -------
    header, data
        As :func:`fishlab.sessionlog.read_session` returns them (``data`` has every column).
    truth : StateEstimates
        Only with ``return_truth``: the plant's true pose, body velocities and accelerations
        (eq. 7) at the camera times, for checking the pipeline.
    """
    design = IdentificationDesign.default() if design is None else design
    camera = CameraModel.default() if camera is None else camera
    rng = np.random.default_rng(design.seed) if rng is None else rng
    if not isinstance(rng, np.random.Generator):
        raise TypeError("simulate_session: rng must be a numpy.random.Generator")
    grid = design_grid(robot, design) if grid is None else grid
    period = robot.period
    active = design.settle_beats + design.average_beats
    # runs of constant command: (pair, duration s, command (gamma_AR, gamma_AL, zeta))
    runs = []
    for _ in range(design.repeats):
        for side, amp, zeta in grid:
            pair = BeatPair.single(robot, amp, zeta, side)
            # stop at the end of the fast stroke (the speed peak): after the power stroke when
            # zeta > 1, at the beat's end (after the fast recovery) otherwise
            extra = robot.beat(amp, zeta).power_time if zeta > 1.0 else 0.0
            cmd = (amp, 0.0, zeta) if side == "right" else (0.0, amp, zeta)
            runs.append((pair, active * period + extra, cmd))
            runs.append((BeatPair.still(robot), design.coast_beats * period, (0.0, 0.0, 1.0)))
    traj, starts = _simulate_runs(robot, runs)
    total = starts[-1]
    n = math.floor(total * camera.frame_rate + 1e-9)
    t = np.arange(n) / camera.frame_rate
    truth = traj.at(t)
    poses = camera.measure(t, truth, rng)
    poses[0] = truth[0, :3]  # the session starts with a located robot
    k = np.minimum(np.searchsorted(starts, t, side="right") - 1, len(runs) - 1)
    cmd = np.array([runs[j][2] for j in k])
    beat_time = np.mod(t - starts[k], period)
    obs = PoseObserver(params=observer_params)
    est = np.zeros((n, 6))
    flags = np.zeros(n, dtype=np.int64)
    for i in range(n):
        missing = bool(np.any(np.isnan(poses[i])))
        e = obs.update(t[i], None if missing else poses[i])
        est[i] = e.state()
        flags[i] = (FLAGS["pose_missing"] if missing else 0) | (0 if e.valid else FLAGS["estimate_invalid"])
        if i == 0 or k[i] != k[i - 1]:
            flags[i] |= FLAGS["new_command"]
    nan = np.full(n, np.nan)
    data = {
        "t": t, "X_meas": poses[:, 0], "Y_meas": poses[:, 1], "psi_meas": poses[:, 2],
        "X_est": est[:, 0], "Y_est": est[:, 1], "psi_est": est[:, 2],
        "vx_est": est[:, 3], "vy_est": est[:, 4], "wz_est": est[:, 5],
        "X_ref": nan, "Y_ref": nan.copy(), "psi_ref": nan.copy(),
        "gamma_AR": cmd[:, 0], "gamma_AL": cmd[:, 1], "zeta": cmd[:, 2],
        "beat_time": beat_time, "solve_time": np.zeros(n), "flags": flags,
    }  # fmt: skip
    header = {
        "kind": "identification (simulated plant, fishlab.identification.sessions.simulate_session)",
        "robot_file": Path(robot.source).name,
        "robot": {f.name: getattr(robot, f.name) for f in fields(robot) if f.name != "source"},
        "gamma0_rad": robot.gamma0,
        "period_s": robot.period,
        "camera": {
            "frame_rate_hz": camera.frame_rate, "image_width_px": camera.image_width_px,
            "tank_length_m": camera.tank_length, "marker_noise_px": camera.marker_noise_px,
            "marker_separation_m": camera.marker_separation,
            "dropout_probability": camera.dropout_probability,
        },
        "observer_epsilon_s": obs.epsilon,
        "design": {
            "settle_beats": design.settle_beats, "average_beats": design.average_beats,
            "coast_beats": design.coast_beats, "repeats": design.repeats,
            "grid": [list(g) for g in grid],
        },
        "true_parameters": {name: getattr(robot, name) for name in PARAMETERS},
    }  # fmt: skip
    if not return_truth:
        return header, data
    acc = np.array([plant_rhs(beat_time[i], truth[i], runs[k[i]][0], robot)[3:] for i in range(n)])
    ones = np.ones(n, dtype=bool)
    return header, data, StateEstimates(t, truth[:, :3].copy(), truth[:, 3:].copy(), acc, ones, ones.copy())


def _simulate_runs(robot: RobotParams, runs, dt_max: float = 2.5e-3):
    """Plant trajectory through consecutive runs ``(pair, duration, command)`` from rest.

    Whole beats use :func:`fishlab.model.simulate_plant`; a final partial beat (a stop in the
    middle of a beat) is integrated with RK4 on :func:`fishlab.model.plant_rhs`, its steps
    ending exactly at the stop. Returns the trajectory and the run start times (plus the end).
    """
    x = np.zeros(6)
    t_now = 0.0
    ts, xs, starts = [np.array([0.0])], [x[None, :]], [0.0]
    for pair, duration, _ in runs:
        whole = math.floor(duration / pair.period + 1e-9)
        if whole:
            tr = simulate_plant(robot, [pair] * whole, x, t0=t_now, dt_max=dt_max)
            ts.append(tr.t[1:])
            xs.append(tr.x[1:])
            x = tr.final
        rest = duration - whole * pair.period
        if rest > 1e-9:
            m = math.ceil(rest / dt_max)
            h = rest / m
            for i in range(m):
                tau = i * h  # the partial beat starts at a beat boundary
                k1 = plant_rhs(tau, x, pair, robot)
                k2 = plant_rhs(tau + 0.5 * h, x + 0.5 * h * k1, pair, robot)
                k3 = plant_rhs(tau + 0.5 * h, x + 0.5 * h * k2, pair, robot)
                k4 = plant_rhs(min(tau + h, rest - 1e-12), x + h * k3, pair, robot)
                x = x + h * (k1 + 2.0 * k2 + 2.0 * k3 + k4) / 6.0
                ts.append(np.array([t_now + whole * pair.period + (i + 1) * h]))
                xs.append(x[None, :])
        t_now += duration
        starts.append(t_now)

    return Trajectory(np.concatenate(ts), np.concatenate(xs)), np.array(starts)


def write_sample(folder=None) -> Path:
    """Write the sample identification log (``data/sample_session/`` by default).

    A short protocol (largest amplitude; right fin at zeta_max, left fin at zeta_min;
    the shortened protocol, :meth:`IdentificationDesign.shortened`) simulated with
    :func:`simulate_session` and the default camera
    (``data/observer.toml``), seed from ``data/identification.toml``, written with
    :class:`SessionLog`.
    """
    folder = data_path("sample_session") if folder is None else Path(folder)
    robot = RobotParams.paper()
    design = IdentificationDesign.default().shortened()
    grid = [("right", design.amplitude_max, robot.zeta_max), ("left", design.amplitude_max, robot.zeta_min)]
    header, data = simulate_session(robot, design, rng=np.random.default_rng(design.seed), grid=grid)
    header["kind"] = "sample identification log (python -m fishlab.identification --write-sample)"
    with SessionLog.create(folder, header, overwrite=True) as log:
        names = list(data)
        for i in range(len(data["t"])):
            log.append({name: data[name][i] for name in names})
    return folder
