"""Fin kinematics (eq. 9) and the cycle-averaged fin forces of the averaged model (eq. 11-13).

Frames and signs follow docs/design.md, decision 2: body x forward, y left, yaw counter-clockwise.
The right fin pivots at ``(0, -C_p)`` with its span along ``(cos g, -sin g)``; the left fin
mirrors it, so its ``f_y`` and ``tau`` change sign. ``gamma`` increases during the power stroke
(the fin rows backward).
"""

from __future__ import annotations

import math

import numba
import numpy as np
from scipy.special import j1

from fishlab.params import FinBeat, ParameterError, RobotParams

__all__ = [
    "averaged_fin_forces",
    "averaged_fin_forces_array",
    "averaged_fin_forces_floats",
    "fin_acceleration",
    "fin_angle",
    "fin_rate",
    "side_sign",
]


def side_sign(side: str) -> float:
    """Mirror sign ``sigma`` of a fin: -1 for ``"right"``, +1 for ``"left"``.

    The fin's pivot is ``(0, sigma C_p)``, its span ``(cos g, sigma sin g)``.
    """
    if side == "right":
        return -1.0
    if side == "left":
        return 1.0
    raise ValueError(f"side must be 'right' or 'left', got {side!r}")


# --- eq. (9), written once as scalar kernels; the plant integrator calls them directly ------
@numba.njit(cache=True, nogil=True)
def _kinematics(tau, gamma0, gammaA, period, zeta, power):
    """Angle (rad), rate (rad/s) and acceleration (rad/s^2) of eq. (9) at time ``tau`` into the
    beat, ``0 <= tau <= period``, in the stroke ``power`` (True) or recovery (False)."""
    if power:
        w = math.pi * (zeta + 1.0) / period
        phi = w * tau
        return (
            gamma0 - gammaA * math.cos(phi),
            gammaA * w * math.sin(phi),
            gammaA * w * w * math.cos(phi),
        )
    w = math.pi * (zeta + 1.0) / (zeta * period)
    phi = w * (tau - period / (zeta + 1.0))
    return (
        gamma0 + gammaA * math.cos(phi),
        -gammaA * w * math.sin(phi),
        -gammaA * w * w * math.cos(phi),
    )


@numba.njit(cache=True, nogil=True)
def _kinematics_at(t, gamma0, gammaA, period, zeta):
    tau = t - period * math.floor(t / period)
    return _kinematics(tau, gamma0, gammaA, period, zeta, tau <= period / (zeta + 1.0))


@numba.vectorize(["float64(float64, float64, float64, float64, float64, int64)"], cache=True)
def _kinematics_ufunc(t, gamma0, gammaA, period, zeta, order):
    return _kinematics_at(t, gamma0, gammaA, period, zeta)[order]


def _checked_time(t) -> np.ndarray:
    t = np.asarray(t, dtype=float)
    if not np.all(np.isfinite(t)):
        raise ValueError("fin kinematics: time t must be finite (got NaN or inf)")
    return t


def _evaluate(t, beat: FinBeat, order: int):
    if not isinstance(beat, FinBeat):
        raise TypeError(f"beat must be a FinBeat, got {type(beat).__name__}")
    out = _kinematics_ufunc(_checked_time(t), beat.gamma0, beat.gammaA, beat.period, beat.zeta, order)
    return float(out) if np.ndim(out) == 0 else out


def fin_angle(t, beat: FinBeat):
    """Fin angle ``gamma(t)`` of eq. (9) in rad, periodic with ``beat.period``; ``t`` in s."""
    return _evaluate(t, beat, 0)


def fin_rate(t, beat: FinBeat):
    """Fin angular rate ``d gamma/dt`` of eq. (9) in rad/s; continuous, zero at both switches."""
    return _evaluate(t, beat, 1)


def fin_acceleration(t, beat: FinBeat):
    """Fin angular acceleration ``d^2 gamma/dt^2`` of eq. (9) in rad/s^2 (jumps at the switches)."""
    return _evaluate(t, beat, 2)


# --- eq. (11)-(13) --------------------------------------------------------------------------
def averaged_fin_forces_array(gamma0, gammaA, period, zeta, robot: RobotParams, exact=False):
    """Right-fin averaged forces of eq. (11)-(13) for arrays of fin parameters.

    Parameters
    ----------
    gamma0, gammaA : array_like
        Bias and amplitude in rad.
    period : array_like
        ``T_p`` in s (> 0).
    zeta : array_like
        Power-to-recovery ratio (> 0).
    robot : RobotParams
    exact : bool
        False: the printed (11), (12), (13). True: the untruncated cycle averages of the same
        reduced model (Bessel ``J_1`` form, no ``m_p`` term).

    Returns
    -------
    fx, fy, tau : ndarray
        Accelerations: ``f_hxR / m1`` in m/s^2, ``f_hyR / m2`` in m/s^2, ``tau_hR / J3`` in rad/s^2.
    """
    g0, gA, Tp, z = np.broadcast_arrays(*(np.asarray(a, dtype=float) for a in (gamma0, gammaA, period, zeta)))
    finite = all(bool(np.all(np.isfinite(x))) for x in (g0, gA, Tp, z))
    _check_fin_parameters(finite, bool(np.all(Tp > 0)), bool(np.all(z > 0)))
    rho, lam, Dp, Sp, Cp, mp = _fin_constants(robot)
    pi2 = math.pi**2
    if exact:
        # (1/6) rho lam Dp Sp^3 <gdot|gdot| (sin g, cos g)> with <.> the exact cycle average:
        # int_0^pi sin^2(phi) cos(a cos phi) dphi = pi J1(a)/a over each stroke.
        common = rho * lam * Dp * Sp**3 * pi2 * gA * j1(gA) * (z**2 - 1.0) / (6.0 * z * Tp**2)
        force_x = common * np.sin(g0)
        force_y = common * np.cos(g0)
    else:
        force_x = (
            Dp * lam * Sp**3 * pi2 * rho * g0 * gA**2 * (-4.0 * g0**2 - 3.0 * (-8.0 + gA**2)) * (-1.0 + z**2)
        ) / (288.0 * z * Tp**2)  # eq. (11) times m1
        force_y = (
            -(gA**2)
            * Sp
            * pi2
            / (96.0 * Tp**2 * z)
            * (
                4.0 * Dp * g0**2 * lam * Sp**2 * rho * (-1.0 + z**2)
                + Dp * (-8.0 + gA**2) * lam * Sp**2 * rho * (-1.0 + z**2)
                - 4.0 * g0**3 * mp * (1.0 + z) ** 2
                - 3.0 * g0 * gA**2 * mp * (1.0 + z) ** 2
            )
        )  # eq. (12) times m2
    # eq. (13): the reduced model's force acts at the pivot (0, -C_p): tau = C_p f_x
    return force_x / robot.m1, force_y / robot.m2, Cp * force_x / robot.J3


def _check_fin_parameters(finite: bool, period_positive: bool, zeta_positive: bool) -> None:
    """The checks of eq. (11)-(13)'s inputs, one message each (array and float forms alike)."""
    if not finite:
        raise ValueError("averaged_fin_forces: fin parameters must be finite (got NaN or inf)")
    if not period_positive:
        raise ValueError("averaged_fin_forces: period must be > 0 s")
    if not zeta_positive:
        raise ValueError("averaged_fin_forces: zeta must be in (0, inf)")


def _fin_constants(robot: RobotParams) -> tuple[float, float, float, float, float, float]:
    """``(rho, lambda, D_p, S_p, C_p, m_p)`` of eq. (11)-(13)."""
    return (robot.water_density, robot.normal_force_coef, robot.fin_chord, robot.fin_span, robot.fin_offset,
            robot.fin_effective_mass)  # fmt: skip


def averaged_fin_forces_floats(gamma0: float, amplitudes, period: float, zeta: float,
                               robot: RobotParams) -> list[tuple[float, float, float]]:  # fmt: skip
    """:func:`averaged_fin_forces_array` (printed eq. 11-13) for a few right-fin amplitudes at one
    bias, period and zeta, as floats: per amplitude ``(fx, fy, tau)``, bitwise the values of
    ``averaged_fin_forces_array(gamma0, [[a] for a in amplitudes], period, [[zeta]], robot)``.

    The same operations in the same order on Python floats (NumPy's elementwise ``+ - * /`` and
    squares round as they do), ``gamma0**3`` through NumPy as there (its array power may differ
    from Python's ``**`` in the last bit); ~10x faster for the allocation's one beat pair per
    control step. Keep in step with :func:`averaged_fin_forces_array` (tests compare them).
    """
    g0, Tp, z = float(gamma0), float(period), float(zeta)
    amps = [float(a) for a in amplitudes]
    _check_fin_parameters(all(math.isfinite(x) for x in (g0, Tp, z, *amps)), Tp > 0, z > 0)
    rho, lam, Dp, Sp, Cp, mp = _fin_constants(robot)
    pi2 = math.pi**2
    g0_2 = g0 * g0
    g0_3 = float(np.asarray(g0) ** 3)
    z_2 = z * z
    Tp_2 = Tp * Tp
    zp_2 = (1.0 + z) * (1.0 + z)
    out = []
    for gA in amps:
        gA_2 = gA * gA
        force_x = (
            Dp * lam * Sp**3 * pi2 * rho * g0 * gA_2 * (-4.0 * g0_2 - 3.0 * (-8.0 + gA_2)) * (-1.0 + z_2)
        ) / (288.0 * z * Tp_2)
        force_y = (
            -gA_2 * Sp * pi2 / (96.0 * Tp_2 * z)
            * (
                4.0 * Dp * g0_2 * lam * Sp**2 * rho * (-1.0 + z_2)
                + Dp * (-8.0 + gA_2) * lam * Sp**2 * rho * (-1.0 + z_2)
                - 4.0 * g0_3 * mp * zp_2
                - 3.0 * g0 * gA_2 * mp * zp_2
            )
        )  # fmt: skip
        out.append((force_x / robot.m1, force_y / robot.m2, Cp * force_x / robot.J3))
    return out


def averaged_fin_forces(beat: FinBeat, robot: RobotParams, side: str = "right", exact: bool = False):
    """Cycle-averaged fin forces and moment, eq. (11)-(13), as accelerations (K = 1).

    Parameters
    ----------
    beat : FinBeat
        The fin's beat pattern (eq. 9).
    robot : RobotParams
    side : {"right", "left"}
        The left fin mirrors the right: its ``f_y`` and ``tau`` change sign (docs/design.md, decision 2).
    exact : bool
        If True, the untruncated averages of the reduced blade-element model (``J_1`` form).

    Returns
    -------
    (fx, fy, tau) : tuple of float
        ``f_hx/m1`` (m/s^2), ``f_hy/m2`` (m/s^2), ``tau_h/J3`` (rad/s^2).
    """
    if not isinstance(beat, FinBeat):
        raise ParameterError(f"beat must be a FinBeat, got {type(beat).__name__}")
    sigma = side_sign(side)
    fx, fy, tau = averaged_fin_forces_array(beat.gamma0, beat.gammaA, beat.period, beat.zeta, robot, exact)
    return float(fx), float(-sigma * fy), float(-sigma * tau)
