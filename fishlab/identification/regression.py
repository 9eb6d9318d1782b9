"""Stage 1 of the identification: the paper's regressions (section IV-A, eq. 7-8).

For each :class:`~fishlab.identification.segments.IdentificationSegment` :func:`segment_rows`
evaluates, on the observer's body-fixed velocities and accelerations,

* the **coasting** rows ``M a - N(v) - lambda H(v) = B(v) (C_D, C_L, C_M)`` (both fins still at
  ``gamma_0``: their plate drag ``lambda H(v)``, :func:`fishlab.model.fin_load` with
  ``gdot = 0``, is moved to the left-hand side with the current ``lambda``), and
* the **steady-turning** balance averaged over whole beats,
  ``mean(M a - N(v)) = B(v) theta_body + lambda mean(H(v, g, gdot)) + mean(I(g, gdot, gddot))``
  (``H`` the hydrodynamic fin load per unit ``lambda``, ``I`` the fin's inertial reaction, whose
  cycle mean is zero). The body and fin terms are evaluated on the observed time series, not at
  the mean velocity (the yaw rate swings by about +-1 rad/s within a beat).

:func:`fit_parameters` alternates the two linear least-squares problems (the ``mldivide`` step,
:func:`numpy.linalg.lstsq`) to their common fixed point, the joint least-squares solution.
Ignoring the stopped fins' load biases the coasting regression even with exact states
(:func:`coasting_bias_without_fins`, notebook 03).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from fishlab.fins import fin_acceleration, fin_angle, fin_rate
from fishlab.identification.design import IdentificationDesign
from fishlab.identification.observer import estimate_states
from fishlab.identification.segments import IdentificationSegment, segment_session
from fishlab.model import fin_load
from fishlab.params import RobotParams

__all__ = ["SegmentRows", "coasting_bias_without_fins", "fit_parameters", "segment_rows"]


def _unit(robot: RobotParams, lam: float) -> RobotParams:
    return robot.with_values(normal_force_coef=lam)


def _fin_loads(vel, g, gd, gdd, robot: RobotParams, side: str):
    """Hydrodynamic load per unit lambda and inertial load of one fin along a time series (N, N m)."""
    r1, r2 = _unit(robot, 1.0), _unit(robot, 2.0)
    n = len(vel)
    hyd = np.zeros((n, 3))
    ine = np.zeros((n, 3))
    for k in range(n):
        l1 = np.array(fin_load(vel[k], g[k], gd[k], gdd[k], r1, side))
        l2 = np.array(fin_load(vel[k], g[k], gd[k], gdd[k], r2, side))
        hyd[k] = l2 - l1
        ine[k] = 2.0 * l1 - l2
    return hyd, ine


def _body_rows(vel, acc, robot: RobotParams):
    """Left-hand side ``M a - N(v)`` (N, N, N m) and the body regressors for (C_D, C_L, C_M).

    Eq. (7)-(8) times (m1, m2, J3): ``m1 a_x - m2 v_y w = -k v_x|V| C_D + k v_x v_y^2/|V| C_L + F_x``,
    ``m2 a_y + m1 v_x w = -k v_y|V| C_D - k v_x^2 v_y/|V| C_L + F_y``,
    ``J3 a_w - (m1 - m2) v_x v_y = -w|w| C_M + M_z``, ``k = rho S_A / 2``.
    """
    vx, vy, wz = vel.T
    speed = np.hypot(vx, vy) + 1e-300
    k = 0.5 * robot.water_density * robot.wetted_area
    lhs = np.column_stack([
        robot.m1 * acc[:, 0] - robot.m2 * vy * wz,
        robot.m2 * acc[:, 1] + robot.m1 * vx * wz,
        robot.J3 * acc[:, 2] - (robot.m1 - robot.m2) * vx * vy,
    ])  # fmt: skip
    reg = np.zeros((len(vx), 3, 3))  # [sample, equation, (C_D, C_L, C_M)]
    reg[:, 0, 0] = -k * vx * speed
    reg[:, 0, 1] = k * vx * vy**2 / speed
    reg[:, 1, 0] = -k * vy * speed
    reg[:, 1, 1] = -k * vx**2 * vy / speed
    reg[:, 2, 2] = -wz * np.abs(wz)
    return lhs, reg


@dataclass(frozen=True)
class SegmentRows:
    """Precomputed regression blocks of one segment (experiment); force units N, N, N m.

    Coasting: ``lhs_c - lambda * hyd_c = reg_c @ (C_D, C_L, C_M)`` per sample.
    Turning (beat means): ``lhs_t - ine_t - reg_t @ (C_D, C_L, C_M) = lambda * hyd_t``.
    """

    segment: IdentificationSegment
    lhs_c: np.ndarray
    reg_c: np.ndarray
    hyd_c: np.ndarray
    lhs_t: np.ndarray
    reg_t: np.ndarray
    hyd_t: np.ndarray
    ine_t: np.ndarray
    t_c: np.ndarray = field(repr=False)


def segment_rows(data: dict, robot: RobotParams, design: IdentificationDesign, estimates=None):
    """Observer estimates and regression blocks of every experiment (segment) of a session.

    Runs the extended HGO two-sided over the whole session (``design.epsilon``) unless
    ``estimates`` (a :class:`fishlab.identification.observer.StateEstimates`) is given.

    Returns
    -------
    rows : list of SegmentRows
    estimates : StateEstimates
    """
    t = np.asarray(data["t"], dtype=float)
    poses = np.column_stack([data["X_meas"], data["Y_meas"], data["psi_meas"]])
    if estimates is None:
        estimates = estimate_states(t, poses, epsilon=design.epsilon, extended=True, two_sided=True)
    vel, acc = estimates.velocity_body, estimates.acceleration_body
    rows = []
    for seg in segment_session(data, robot, design):
        beat = robot.beat(seg.gamma_A, seg.zeta)
        other = "left" if seg.side == "right" else "right"
        # turning: both fins' loads along the observed motion, then beat means
        s = seg.turning
        # fin phase from the experiment's beat clock (equals the logged beat_time; also works
        # when a log has no beat_time: beats are then taken to start with the command)
        tb = np.mod(t[s] - seg.t_start, robot.period)
        g, gd, gdd = fin_angle(tb, beat), fin_rate(tb, beat), fin_acceleration(tb, beat)
        n_t = len(tb)
        hyd_a, ine_a = _fin_loads(vel[s], g, gd, gdd, robot, seg.side)
        g0 = np.full(n_t, robot.gamma0)
        zero = np.zeros(n_t)
        hyd_b, ine_b = _fin_loads(vel[s], g0, zero, zero, robot, other)
        lhs, reg = _body_rows(vel[s], acc[s], robot)
        # coasting: both fins still at gamma_0
        c = seg.coasting
        vc = vel[c]
        n_c = len(vc)
        g0c, zc = np.full(n_c, robot.gamma0), np.zeros(n_c)
        hyd_c = _fin_loads(vc, g0c, zc, zc, robot, "right")[0] + _fin_loads(vc, g0c, zc, zc, robot, "left")[0]
        lhs_c, reg_c = _body_rows(vc, acc[c], robot)
        rows.append(SegmentRows(
            seg, lhs_c, reg_c, hyd_c,
            lhs.mean(axis=0), reg.mean(axis=0), (hyd_a + hyd_b).mean(axis=0), (ine_a + ine_b).mean(axis=0),
            t[c],
        ))  # fmt: skip
    if not rows:
        raise ValueError("segment_rows: no single-fin experiment found in the session")
    return rows, estimates


def _solve_body(rows, lam: float, scale: np.ndarray) -> np.ndarray:
    """Coasting regression (mldivide): (C_D, C_L) from the surge/sway rows, C_M from yaw rows."""
    lhs = np.concatenate([r.lhs_c - lam * r.hyd_c for r in rows])
    reg = np.concatenate([r.reg_c for r in rows])
    if len(lhs) < 3:
        raise ValueError("coasting regression: not enough coasting samples")
    A = np.concatenate([reg[:, 0, :2], reg[:, 1, :2]]) / scale[0]
    b = np.concatenate([lhs[:, 0], lhs[:, 1]]) / scale[0]
    cd_cl = np.linalg.lstsq(A, b, rcond=None)[0]
    cm = np.linalg.lstsq(reg[:, 2, 2:], lhs[:, 2], rcond=None)[0]
    return np.array([cd_cl[0], cd_cl[1], cm[0]])


def _solve_lambda(rows, body: np.ndarray, scale: np.ndarray) -> float:
    """Steady-turning regression: lambda from the beat-mean balance of every experiment."""
    y = np.concatenate([(r.lhs_t - r.ine_t - r.reg_t @ body) / scale for r in rows])
    h = np.concatenate([r.hyd_t / scale for r in rows])
    return float(np.linalg.lstsq(h[:, None], y, rcond=None)[0][0])


def fit_parameters(rows, iterations: int = 30, lam0: float | None = None, include_fins: bool = True):
    """Alternate the coasting and turning regressions to their fixed point.

    Parameters
    ----------
    rows : list of SegmentRows
    iterations : int
        Maximum alternations (stops when lambda changes by < 1e-10 relative).
    lam0 : float, optional
        Lambda used in the first coasting regression (default 0: the stopped-fin load left out
        of the first pass). The alternation converges from any start because the stopped-fin
        load is a small part of the coasting balance (weak coupling).
    include_fins : bool
        False reproduces the naive coasting regression that ignores the stopped fins' load
        (and then lambda is not re-used in the coasting step).

    Returns
    -------
    ndarray (4,)
        ``(C_D, C_L, C_M, lambda)``.
    """
    # equation scales: typical magnitude of each turning-row regressor (equal weight per equation)
    scale = np.sqrt(np.mean([r.hyd_t**2 for r in rows], axis=0)) + 1e-300
    lam = 0.0 if lam0 is None else float(lam0)
    body = _solve_body(rows, lam if include_fins else 0.0, np.ones(1))
    for _ in range(max(1, iterations)):
        new = _solve_lambda(rows, body, scale)
        body = _solve_body(rows, new if include_fins else 0.0, np.ones(1))
        done = abs(new - lam) <= 1e-10 * max(1.0, abs(new))
        lam = new
        if done:
            break
    return np.array([*body, lam])


def coasting_bias_without_fins(rows, lam: float) -> np.ndarray:
    """Body coefficients (C_D, C_L, C_M) of the coasting regression with and without the
    stopped fins' load (rows of the same data). Returns shape (2, 3): with, without."""
    return np.array([_solve_body(rows, lam, np.ones(1)), _solve_body(rows, 0.0, np.ones(1))])
