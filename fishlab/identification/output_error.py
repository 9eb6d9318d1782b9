"""Stage 2 of the identification: output-error least squares (beyond the paper).

At the default camera noise (0.3 px, 1.8 mm/px) the coasting robot moves at a few mm/s, as small
as the extended HGO's velocity noise, so stage 1's regressors
(:mod:`~fishlab.identification.regression`) are noisy (errors-in-variables) and its estimates are
far off (notebook 03). :func:`refine_parameters` keeps the same plant model (eq. 7-8 with the
blade-element fins) but fits its simulated response to the measured poses of each coasting record
(:func:`model_coasting`) and to the observed mean velocity of each steady-turning window
(:func:`frame_velocity_mean`, :func:`model_turning_mean`): nonlinear least squares started from
stage 1, which removes the derivatives of noisy data. It also returns the per-experiment
Jacobian blocks for the one-step bootstrap (:mod:`~fishlab.identification.bootstrap`).

Simulation idealisation: a stopped fin returns to ``gamma_0`` instantly (no load from that
return stroke); the tank walls are ignored.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fishlab.identification.design import robot_with_theta
from fishlab.identification.observer import CameraModel
from fishlab.identification.segments import IdentificationSegment
from fishlab.model import BeatPair, simulate_plant
from fishlab.params import RobotParams

__all__ = ["frame_velocity_mean", "model_coasting", "model_turning_mean", "refine_parameters"]


@dataclass(frozen=True)
class _Problem:
    """Data of the output-error fit: coasting pose records and steady-turning mean velocities."""

    segments: list
    coast_t: list  # measured times per coasting record (s)
    coast_y: list  # measured poses (m, m, rad wrapped); rows with a pose only
    coast_x0: list  # initial-state guesses at the stop (observer)
    turn_t: list  # (window times, measured-frame mask) per turning record
    turn_mean: np.ndarray  # observed frame_velocity_mean per experiment (n, 3)
    turn_sem: np.ndarray  # its standard error (n, 3)
    sig: np.ndarray  # pose noise (m, m, rad)


def _problem(data, robot, rows, estimates, camera: CameraModel) -> _Problem:
    t = np.asarray(data["t"], dtype=float)
    poses = np.column_stack([data["X_meas"], data["Y_meas"], data["psi_meas"]])
    vel = estimates.velocity_body
    segments, ct, cy, cx0, tt, tm, ts = [], [], [], [], [], [], []
    for r in rows:
        e = r.segment
        c = e.coast_all
        if c.stop - c.start < 6:
            continue
        ok = ~np.any(np.isnan(poses[c]), axis=1)
        i0 = c.start
        x0 = np.concatenate([estimates.pose[i0], vel[i0]])
        s = e.turning
        valid = ~np.any(np.isnan(poses[s]), axis=1)
        mean, per_beat = frame_velocity_mean(t[s], poses[s], robot.period)
        sem = per_beat.std(axis=0, ddof=1) / math.sqrt(len(per_beat)) if len(per_beat) > 1 else np.abs(mean)
        segments.append(e)
        ct.append(t[c][ok])
        cy.append(poses[c][ok])
        cx0.append(x0)
        tt.append((t[s], valid))
        tm.append(mean)
        ts.append(sem)
    if not segments:
        raise ValueError("identify: no experiment with a coasting record")
    sem = np.array(ts)
    floor = 0.05 * np.sqrt(np.mean(np.array(tm) ** 2, axis=0)) + 1e-12
    sem = np.maximum(sem, floor[None, :] * 0.1)
    sig = np.array([camera.position_noise, camera.position_noise, camera.heading_noise]) + 1e-12
    return _Problem(segments, ct, cy, cx0, tt, np.array(tm), sem, sig)


def model_coasting(robot: RobotParams, seg: IdentificationSegment, state0, times) -> np.ndarray:
    """Plant states (n, 6) at ``times`` (s) coasting from ``state0`` at ``seg.t_stop`` with both
    fins still at ``gamma_0`` (``robot`` carries the parameter values to use)."""
    times = np.asarray(times, dtype=float)
    nb = max(1, math.ceil((times[-1] - seg.t_stop) / robot.period + 1e-9))
    tr = simulate_plant(robot, [BeatPair.still(robot)] * nb, np.asarray(state0, dtype=float), t0=seg.t_stop)
    return tr.at(times)


def frame_velocity_mean(times, poses, period: float | None = None):
    """Mean body-fixed velocity over a window, from consecutive camera frames.

    Each pair of consecutive measured frames gives ``v = R(psi_mid)^T (P_{k+1} - P_k) / dt`` and
    ``omega = (psi_{k+1} - psi_k) / dt`` (heading unwrapped, ``psi_mid`` the pair's mean); the
    statistic is their mean over the pairs. The position noise nearly cancels in the sum (it
    telescopes up to the slow rotation), so no observer is needed, and the same statistic of the
    model's poses is compared with it in :func:`refine_parameters` (consistent by construction).

    Returns
    -------
    mean : ndarray (3,)
        m/s, m/s, rad/s.
    per_beat : ndarray (beats, 3)
        The same statistic per whole ``period`` (for the standard error); one row if ``period``
        is None.
    """
    times = np.asarray(times, dtype=float)
    poses = np.asarray(poses, dtype=float)
    ok = ~np.any(np.isnan(poses), axis=1)
    idx = np.flatnonzero(ok)
    if len(idx) < 3:
        raise ValueError("frame_velocity_mean: fewer than three measured frames in the window")
    psi = np.unwrap(poses[idx, 2])
    pairs = np.flatnonzero(np.diff(idx) == 1)  # consecutive frames both measured
    if len(pairs) < 2:
        raise ValueError("frame_velocity_mean: no consecutive measured frames in the window")
    a, b = pairs, pairs + 1
    dt = times[idx[b]] - times[idx[a]]
    mid = 0.5 * (psi[a] + psi[b])
    dx = poses[idx[b], 0] - poses[idx[a], 0]
    dy = poses[idx[b], 1] - poses[idx[a], 1]
    c, sn = np.cos(mid), np.sin(mid)
    v = np.column_stack([(c * dx + sn * dy) / dt, (-sn * dx + c * dy) / dt, (psi[b] - psi[a]) / dt])
    if period is None:
        return v.mean(axis=0), v.mean(axis=0)[None, :]
    beat = np.floor((times[idx[a]] - times[0]) / period + 1e-9).astype(int)
    per_beat = np.array([v[beat == k].mean(axis=0) for k in np.unique(beat)])
    return v.mean(axis=0), per_beat


def model_turning_mean(robot: RobotParams, seg: IdentificationSegment, times, valid=None) -> np.ndarray:
    """The plant's :func:`frame_velocity_mean` (3,) over the steady-turning window's sample
    ``times`` (frames where ``valid`` is False are left out as in the data), the experiment's
    beats simulated from rest at ``seg.t_start``."""
    pair = BeatPair.single(robot, seg.gamma_A, seg.zeta, seg.side, check=False)  # a logged command
    tr = simulate_plant(robot, [pair] * seg.beats, np.zeros(6), t0=seg.t_start)
    times = np.asarray(times, dtype=float)
    poses = tr.at(times)[:, :3]
    if valid is not None:
        poses[~np.asarray(valid, dtype=bool)] = np.nan
    return frame_velocity_mean(times, poses)[0]


def _residual_blocks(params, prob: _Problem, robot: RobotParams):
    """Residual blocks per experiment: coasting poses / noise, turning means / standard error."""
    rob = robot_with_theta(robot, params[:4])
    blocks = []
    for i, e in enumerate(prob.segments):
        pred = model_coasting(rob, e, params[4 + 6 * i : 10 + 6 * i], prob.coast_t[i])
        res = (pred[:, :3] - prob.coast_y[i]) / prob.sig
        dpsi = (pred[:, 2] - prob.coast_y[i][:, 2] + math.pi) % (2 * math.pi) - math.pi
        res[:, 2] = dpsi / prob.sig[2]
        mean = model_turning_mean(rob, e, *prob.turn_t[i])
        blocks.append(np.concatenate([res.ravel(), (mean - prob.turn_mean[i]) / prob.turn_sem[i]]))
    return blocks


def refine_parameters(data, robot, rows, estimates, theta0, camera: CameraModel | None = None,
                      max_nfev: int = 200):  # fmt: skip
    """Stage 2: output-error least squares of all four parameters (nonlinear).

    Unknowns: ``theta = (C_D, C_L, C_M, lambda)`` and every coasting record's state at the stop
    (6 per experiment, nuisance). Residuals: the plant (stopped fins at ``gamma_0``) simulated
    from that state against the measured poses (divided by the camera noise), and the
    steady-turning mean body velocity (:func:`frame_velocity_mean` of the plant's poses at the
    same frames) against the same statistic of the measured poses (divided by its standard error
    from the per-beat scatter). Starts from ``theta0`` (stage 1) and the observer's states.

    Returns
    -------
    theta : ndarray (4,)
    jac_blocks : per-experiment (J_global, J_local, residual) at the solution, for the
        one-step bootstrap.
    fit : dict
        The fitted coasting states at the stop and the data the fit used (for figures).
    """
    from scipy.optimize import least_squares
    from scipy.sparse import lil_matrix

    camera = CameraModel.default() if camera is None else camera
    prob = _problem(data, robot, rows, estimates, camera)
    n = len(prob.segments)
    # positive parameters in log form; a stage-1 value that is not positive is replaced by an
    # order-of-magnitude prior (_prior_scale), which the log form corrects quickly
    theta0 = np.asarray(theta0, dtype=float)
    start = np.where(np.isfinite(theta0) & (theta0 > 0), theta0, _prior_scale(robot))
    x0 = np.concatenate([np.log(start), *prob.coast_x0])
    sizes = [len(b) for b in _residual_blocks(_unlog(x0), prob, robot)]
    offsets = np.concatenate([[0], np.cumsum(sizes)])
    sparsity = lil_matrix((offsets[-1], len(x0)), dtype=int)
    sparsity[:, :4] = 1
    for i in range(n):
        sparsity[offsets[i] : offsets[i + 1], 4 + 6 * i : 10 + 6 * i] = 1

    def fun(p):
        return np.concatenate(_residual_blocks(_unlog(p), prob, robot))

    sol = least_squares(fun, x0, jac_sparsity=sparsity, x_scale="jac", max_nfev=max_nfev)
    J = sol.jac.toarray() if hasattr(sol.jac, "toarray") else np.asarray(sol.jac)
    blocks = []
    for i in range(n):
        rows_i = slice(offsets[i], offsets[i + 1])
        blocks.append((J[rows_i, :4], J[rows_i, 4 + 6 * i : 10 + 6 * i], sol.fun[rows_i]))
    theta = np.exp(sol.x[:4])
    fit = {"segments": prob.segments, "states": sol.x[4:].reshape(n, 6), "coast_t": prob.coast_t,
           "coast_y": prob.coast_y, "turn_t": prob.turn_t, "turn_mean": prob.turn_mean,
           "turn_sem": prob.turn_sem}  # fmt: skip
    # bootstrap blocks in the natural parameters: d/dtheta = d/dlog(theta) / theta
    blocks = [(Jg / theta[None, :], Jl, r) for Jg, Jl, r in blocks]
    return theta, blocks, fit


def _unlog(p: np.ndarray) -> np.ndarray:
    q = np.array(p, dtype=float)
    q[:4] = np.exp(np.clip(q[:4], -50.0, 50.0))
    return q


def _prior_scale(robot: RobotParams) -> np.ndarray:
    """Order-of-magnitude starting values that use no knowledge of the answer: C_D = 0.5,
    C_L = 0.1 (streamlined body), C_M = J3 (kg m^2), lambda = 1."""
    return np.array([0.5, 0.1, robot.J3, 1.0])
