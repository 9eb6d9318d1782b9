"""Linear analysis of the PID baseline (section IV-B) with python-control (notebook 05).

The averaged model (10) is linearised about steady straight swimming (:func:`swimming_point`,
:func:`linearize`). At that point it splits into a surge subsystem ``(X, v_cx)`` driven by
``u_p1 = gamma_AR + gamma_AL`` and a lateral subsystem ``(psi, v_cy, omega_z)`` driven by
``u_p2 = gamma_AR - gamma_AL`` (:func:`pid_plants`). For a reference point far ahead on the body
x axis, ``r_e = d - X`` and ``phi_e = -psi`` to first order, so each PID closes a unity
negative-feedback loop around its plant. The fin command is held over each 1 s beat, so the plants
are discretised with a zero-order hold at ``t_s`` (:func:`control.c2d`), which is exactly what the
averaged model sees; the PIDs are the discrete laws of :mod:`fishlab.control.pid`
(:func:`pid_transfer_function`). :func:`ultimate_gain` finds the Ziegler-Nichols ultimate gain and
period of a sampled plant under proportional control, :func:`ziegler_nichols` the classic
closed-loop ZN PID gains, and :func:`closed_loop_averaged` runs any controller on the averaged
model, one command per beat.

Notebook 05's studies are functions here too: :func:`zn_comparison` (the paper's gains against
the ZN gains of this model, the heading linearised at a steady turn, :func:`turn_rate_damping`),
:func:`limit_cycle` (the describing function of the quadratic yaw damping,
:func:`describing_function_damping`, predicts the heading loop's limit cycle, checked on the
nonlinear averaged model) and :func:`straight_line_run` (the PID along a straight reference).

``import control`` happens inside the functions that need it, so ``import fishlab.control``
stays light.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fishlab.control.common import FinCommand
from fishlab.metrics import orientation_error, position_error
from fishlab.model import (
    BeatPair,
    Scaling,
    Trajectory,
    averaged_rhs,
    body_terms,
    fin_inputs,
    simulate_averaged,
)
from fishlab.params import RobotParams
from fishlab.reference import Reference, piecewise_reference

__all__ = [
    "SwimmingPoint",
    "UltimateGain",
    "swimming_point",
    "linearize",
    "pid_plants",
    "pid_transfer_function",
    "closed_loop_poles",
    "ultimate_gain",
    "ziegler_nichols",
    "heading_loop",
    "stabilising_yaw_damping",
    "closed_loop_averaged",
    "GAIN_UNITS",
    "turn_rate_damping",
    "describing_function_damping",
    "limit_cycle_amplitude",
    "heading_plant",
    "ZNComparison",
    "zn_comparison",
    "LimitCycle",
    "limit_cycle",
    "StraightRun",
    "straight_line_run",
]

#: State indices of the surge and lateral subsystems in ``(X, Y, psi, v_cx, v_cy, omega_z)``.
SURGE = (0, 3)
LATERAL = (2, 4, 5)


@dataclass(frozen=True)
class SwimmingPoint:
    """Steady straight forward swimming with both fins beating alike.

    Attributes
    ----------
    gamma_A : float     rad, ``gamma_AR = gamma_AL``
    zeta : float        ``zeta_f`` of both fins
    speed : float       m/s, steady surge ``v_cx`` where ``f1(v, 0, 0) + u1 = 0``
    state : ndarray     ``(0, 0, 0, speed, 0, 0)``
    u : ndarray         fin inputs ``(u1, u2, u3)`` of eq. (19)-(21) at this point
    """

    gamma_A: float
    zeta: float
    speed: float
    state: np.ndarray
    u: np.ndarray


def swimming_point(
    robot: RobotParams, amplitude: float, zeta: float | None = None, scaling: Scaling | None = None
) -> SwimmingPoint:
    """Steady straight swimming of the averaged model (10) for equal fin beats.

    Parameters
    ----------
    robot : RobotParams
    amplitude : float
        ``gamma_A`` of both fins in rad, in ``(0, amplitude_max]``.
    zeta : float, optional
        ``zeta_f`` (> 1 for forward thrust); default ``robot.zeta_max``.
    scaling : Scaling, optional
        K = 1 when None.

    Returns
    -------
    SwimmingPoint
        The surge speed solves ``f1(v, 0, 0) + u1 = 0`` (eq. 8, 10): ``v = sqrt(m1 u1 / c1)``.
    """
    zeta = robot.zeta_max if zeta is None else float(zeta)
    if not (math.isfinite(amplitude) and 0.0 < amplitude <= robot.amplitude_max):
        raise ValueError(f"amplitude = {amplitude!r} rad must be in (0, amplitude_max]")
    pair = BeatPair(robot.beat(amplitude, zeta), robot.beat(amplitude, zeta))
    u = fin_inputs(pair, robot, scaling)
    if not u[0] > 0.0:
        raise ValueError(f"zeta = {zeta!r} gives no forward thrust (u1 = {u[0]!r} m/s^2)")
    speed = math.sqrt(robot.m1 * u[0] / robot.c1)
    state = np.array([0.0, 0.0, 0.0, speed, 0.0, 0.0])
    return SwimmingPoint(float(amplitude), zeta, speed, state, u)


def linearize(robot: RobotParams, point: SwimmingPoint, scaling: Scaling | None = None, step: float = 1e-6):
    """Jacobians of the averaged model (10) at ``point`` by central differences.

    Returns
    -------
    A : ndarray, shape (6, 6)
        ``d(dx/dt)/dx``.
    B : ndarray, shape (6, 2)
        ``d(dx/dt)/d(u_p1, u_p2)`` with ``gamma_AR = (u_p1 + u_p2)/2``,
        ``gamma_AL = (u_p1 - u_p2)/2`` (section IV-B), same ``zeta``; rad^-1 units of the state rates.
    """
    x0, u0 = point.state, point.u
    A = np.zeros((6, 6))
    for j in range(6):
        h = step * max(1.0, abs(x0[j]))
        e = np.zeros(6)
        e[j] = h
        A[:, j] = (averaged_rhs(x0 + e, u0, robot) - averaged_rhs(x0 - e, u0, robot)) / (2.0 * h)

    def u_of(g_R, g_L):
        return fin_inputs(BeatPair(robot.beat(g_R, point.zeta), robot.beat(g_L, point.zeta)), robot, scaling)

    g = point.gamma_A
    h = step * max(1.0, g)
    du_dgR = (u_of(g + h, g) - u_of(g - h, g)) / (2.0 * h)
    du_dgL = (u_of(g, g + h) - u_of(g, g - h)) / (2.0 * h)
    du_dup = np.column_stack([0.5 * (du_dgR + du_dgL), 0.5 * (du_dgR - du_dgL)])
    B = np.zeros((6, 2))
    B[3:, :] = du_dup  # u enters the velocity rates additively (eq. 22)
    return A, B


def pid_plants(A: np.ndarray, B: np.ndarray, coupling_tol: float = 1e-8):
    """The two single-loop plants the PIDs see, as continuous ``control.StateSpace``.

    ``P1``: ``u_p1`` (rad) to the distance swum along the body x axis, ``X`` (m), states
    ``(X, v_cx)``; ``P2``: ``u_p2`` (rad) to the heading ``psi`` (rad), states
    ``(psi, v_cy, omega_z)``. Raises ``ValueError`` if the two subsystems are coupled (any cross
    entry of ``A`` or ``B`` above ``coupling_tol``), which is true at straight, symmetric swimming.
    """
    import control

    s, lat = list(SURGE), list(LATERAL)
    cross = max(
        np.abs(A[np.ix_(s, lat)]).max(), np.abs(A[np.ix_(lat, s)]).max(),
        abs(B[s, 1]).max(), abs(B[lat, 0]).max(),
    )  # fmt: skip
    if cross > coupling_tol:
        raise ValueError(f"surge and lateral subsystems are coupled (largest cross term {cross:.3g})")
    P1 = control.ss(A[np.ix_(s, s)], B[s, 0:1], [[1.0, 0.0]], [[0.0]])
    P2 = control.ss(A[np.ix_(lat, lat)], B[lat, 1:2], [[1.0, 0.0, 0.0]], [[0.0]])
    return P1, P2


def pid_transfer_function(kp: float, ki: float, kd: float, ts: float):
    """The discrete PID law of :class:`fishlab.control.PID` as a ``control.TransferFunction``.

    ``C(z) = K_P + K_I t_s z/(z - 1) + K_D (z - 1)/(t_s z)`` (backward-Euler integral including the
    current sample, backward-difference derivative), sample time ``ts`` in s.
    """
    import control

    for name, value in (("kp", kp), ("ki", ki), ("kd", kd)):
        if not (math.isfinite(value) and value >= 0):
            raise ValueError(f"{name} = {value!r} must be finite and >= 0")
    if not (math.isfinite(ts) and ts > 0):
        raise ValueError(f"ts = {ts!r} s must be > 0")
    num = [kp * ts + ki * ts**2 + kd, -kp * ts - 2.0 * kd, kd]
    den = [ts, -ts, 0.0]
    return control.tf(num, den, ts)


def closed_loop_poles(loop) -> np.ndarray:
    """Poles of ``L / (1 + L)`` for a SISO discrete loop transfer function ``L``."""
    import control

    L = control.tf(loop)
    num, den = np.atleast_1d(L.num[0][0]), np.atleast_1d(L.den[0][0])
    n = max(len(num), len(den))
    char = np.pad(den, (n - len(den), 0)) + np.pad(num, (n - len(num), 0))
    return np.roots(np.trim_zeros(char, "f"))


@dataclass(frozen=True)
class UltimateGain:
    """Proportional-control stability of a sampled plant (Ziegler-Nichols closed-loop method).

    Attributes
    ----------
    k_low : float or None    smallest stabilising gain (0 if stable from K -> 0+), None if none
    k_u : float or None      ultimate gain: the loop oscillates at K = k_u; None if never stable
    period_u : float or None ultimate period T_u in s (2 pi / oscillation frequency at k_u)
    pole_u : complex or None the closed-loop pole on the unit circle at k_u
    """

    k_low: float | None
    k_u: float | None
    period_u: float | None
    pole_u: complex | None


def ultimate_gain(plant_d, k_min: float = 1e-6, k_max: float = 1e6, n: int = 1201) -> UltimateGain:
    """Ultimate gain and period of ``K * plant_d`` in unity negative feedback.

    Scans ``K`` over ``logspace(k_min, k_max, n)``, then bisects the upper end of the stable range
    to 1e-10 relative; ``T_u = 2 pi t_s / |arg z_u|`` from the closed-loop pole ``z_u`` that reaches
    the unit circle there.
    """
    import control

    ts = plant_d.dt
    if not (isinstance(ts, int | float) and ts > 0):
        raise ValueError("ultimate_gain: plant_d must be a discrete-time system with dt > 0")
    P = control.tf(plant_d)
    num, den = np.atleast_1d(P.num[0][0]).astype(float), np.atleast_1d(P.den[0][0]).astype(float)
    size = max(len(num), len(den))
    num, den = np.pad(num, (size - len(num), 0)), np.pad(den, (size - len(den), 0))

    def poles(k):  # roots of den + k num, as closed_loop_poles(k * P) without building systems
        return np.roots(np.trim_zeros(den + k * num, "f"))

    def radius(k):
        return np.abs(poles(k)).max()

    ks = np.logspace(math.log10(k_min), math.log10(k_max), n)
    stable = np.array([radius(k) < 1.0 for k in ks])
    if not stable.any():
        return UltimateGain(None, None, None, None)
    first = int(np.argmax(stable))
    last = first + int(np.argmin(stable[first:])) - 1 if not stable[first:].all() else n - 1
    k_low = 0.0 if first == 0 else float(ks[first])
    if last == n - 1:
        return UltimateGain(k_low, None, None, None)
    lo, hi = ks[last], ks[last + 1]
    while hi - lo > 1e-10 * hi:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if radius(mid) < 1.0 else (lo, mid)
    roots = poles(hi)
    pole = complex(roots[np.argmax(np.abs(roots))])
    angle = abs(np.angle(pole))
    period = 2.0 * math.pi * ts / angle if angle > 1e-9 else None
    return UltimateGain(k_low, float(hi), period, pole)


def ziegler_nichols(k_u: float, period_u: float) -> tuple[float, float, float]:
    """Classic Ziegler-Nichols closed-loop PID: ``K_P = 0.6 K_u``, ``T_i = T_u/2``, ``T_d = T_u/8``.

    Returns ``(K_P, K_I, K_D) = (0.6 K_u, 1.2 K_u / T_u, 0.075 K_u T_u)`` (units of ``K_u``, times
    1/s and s).
    """
    if not (math.isfinite(k_u) and k_u > 0 and math.isfinite(period_u) and period_u > 0):
        raise ValueError(f"ziegler_nichols: need K_u > 0 and T_u > 0 s, got {k_u!r}, {period_u!r}")
    return 0.6 * k_u, 1.2 * k_u / period_u, 0.075 * k_u * period_u


def turn_rate_damping(robot: RobotParams, omega: float) -> float:
    """Linear yaw damping (1/s) of the quadratic damping ``c4 omega|omega|`` (eq. 8) linearised at
    a steady turn rate ``omega`` (rad/s): ``d = 2 c4 |omega|`` (zero at straight swimming)."""
    if not math.isfinite(omega):
        raise ValueError(f"omega = {omega!r} rad/s must be finite")
    return 2.0 * robot.c4 * abs(omega)


def describing_function_damping(robot: RobotParams, amplitude: float) -> float:
    """Equivalent linear yaw damping (1/s) of ``c4 omega|omega|`` for a sinusoidal yaw rate of
    ``amplitude`` Omega (rad/s): the describing function ``d_eq = 8 c4 Omega / (3 pi)``."""
    if not (math.isfinite(amplitude) and amplitude >= 0):
        raise ValueError(f"amplitude = {amplitude!r} rad/s must be finite and >= 0")
    return 8.0 * robot.c4 * amplitude / (3.0 * math.pi)


def limit_cycle_amplitude(robot: RobotParams, damping: float) -> float:
    """The yaw-rate amplitude Omega (rad/s) at which :func:`describing_function_damping` equals
    ``damping`` (1/s): ``Omega = 3 pi d / (8 c4)``."""
    if not (math.isfinite(damping) and damping >= 0):
        raise ValueError(f"damping = {damping!r} 1/s must be finite and >= 0")
    return 3.0 * math.pi * damping / (8.0 * robot.c4)


def heading_plant(A: np.ndarray, B: np.ndarray, ts: float = 1.0, yaw_damping: float = 0.0):
    """The heading plant ``P_2`` (``u_p2`` rad to ``psi`` rad) sampled with a zero-order hold at
    ``ts`` (s), with ``yaw_damping`` (1/s, >= 0) added to ``-d(omega_dot)/d(omega)``
    (:func:`turn_rate_damping`, :func:`describing_function_damping`)."""
    import control

    if not (math.isfinite(yaw_damping) and yaw_damping >= 0):
        raise ValueError(f"yaw_damping = {yaw_damping!r} 1/s must be finite and >= 0")
    A = np.array(A, dtype=float)
    A[5, 5] -= yaw_damping
    return control.c2d(pid_plants(A, B)[1], ts, "zoh")


def heading_loop(A: np.ndarray, B: np.ndarray, gains, ts: float = 1.0, yaw_damping: float = 0.0):
    """Discrete loop transfer function ``C_2(z) P_2(z)`` of the heading PID.

    ``gains`` is a :class:`fishlab.control.PIDGains`; ``yaw_damping`` (1/s, >= 0) is added to
    ``-d(omega_dot)/d(omega)``: the linearisation of ``c4 omega|omega|`` at a steady turn rate
    ``omega*`` is ``2 c4 |omega*|`` (:func:`turn_rate_damping`), and its describing function at a
    rate amplitude ``Omega`` is ``8 c4 Omega / (3 pi)`` (:func:`describing_function_damping`). At
    straight swimming the exact linearisation has none.
    """
    return pid_transfer_function(*gains.channel(2), ts) * heading_plant(A, B, ts, yaw_damping)


def stabilising_yaw_damping(
    A: np.ndarray, B: np.ndarray, gains, ts: float = 1.0, d_max: float = 100.0
) -> float:
    """Smallest extra linear yaw damping (1/s) that makes the heading loop of ``gains`` stable.

    Bisection (to 1e-6 relative) over ``[0, d_max]`` on the closed-loop spectral radius of
    :func:`heading_loop`; 0 if it is stable without. Raises ``ValueError`` if ``d_max`` does not
    stabilise it.
    """

    def stable(d):
        return np.abs(closed_loop_poles(heading_loop(A, B, gains, ts, d))).max() < 1.0

    if stable(0.0):
        return 0.0
    if not stable(d_max):
        raise ValueError(f"heading loop not stable even with yaw damping {d_max} 1/s")
    lo, hi = 0.0, d_max
    while hi - lo > 1e-6 * hi:
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if stable(mid) else (mid, hi)
    return hi


def closed_loop_averaged(
    controller, robot: RobotParams, reference, state0, steps: int, t0: float = 0.0,
    scaling: Scaling | None = None, dt: float = 0.01,
) -> tuple[Trajectory, list[FinCommand], np.ndarray]:  # fmt: skip
    """Run ``controller`` on the averaged model (10), one command per fin beat.

    At each sample ``t_k = t0 + k T_p`` the controller reads the exact averaged-model state and
    ``reference.sample(t_k)``; its command's beats are held for one period while
    :func:`fishlab.model.simulate_averaged` integrates (RK4, step ``dt``).

    Returns
    -------
    trajectory : Trajectory
        Every integration step.
    commands : list of FinCommand
        One per sample.
    samples : ndarray, shape (steps + 1, 6)
        The state at each sample time (the last one after the final beat).
    """
    if not (isinstance(steps, int) and steps >= 1):
        raise ValueError(f"steps = {steps!r} must be an integer >= 1")
    x = np.asarray(state0, dtype=float).copy()
    body_terms(x[3], x[4], x[5], robot)  # validates finiteness
    t = float(t0)
    parts_t, parts_x, commands, samples = [np.array([t])], [x[None, :]], [], [x.copy()]
    for _ in range(steps):
        cmd = controller.step(t, x, reference.sample(t))
        pair = cmd.beats(robot)
        traj = simulate_averaged(robot, [pair], x, scaling=scaling, t0=t, dt=dt)
        parts_t.append(traj.t[1:])
        parts_x.append(traj.x[1:])
        commands.append(cmd)
        x = traj.final
        t += pair.period
        samples.append(x.copy())
    return Trajectory(np.concatenate(parts_t), np.concatenate(parts_x)), commands, np.array(samples)


#: The six gains of section IV-B in :meth:`fishlab.control.PIDGains.channel` order (PID 1, then
#: PID 2; each K_P, K_I, K_D) with the SI units fishlab reads them in.
GAIN_UNITS = (("K_P1", "rad/m"), ("K_I1", "rad/(m s)"), ("K_D1", "rad s/m"),
              ("K_P2", "rad/rad"), ("K_I2", "1/s"), ("K_D2", "s"))  # fmt: skip


@dataclass(frozen=True)
class ZNComparison:
    """The paper's PID gains against the Ziegler-Nichols gains of the sampled linear model.

    Attributes
    ----------
    distance : UltimateGain          of ``P_1`` (ZOH at ``t_s``)
    heading_straight : UltimateGain  of ``P_2`` at straight swimming (no yaw damping)
    heading_turning : UltimateGain   of ``P_2`` with the damping of a steady turn at ``omega_turn``
    omega_turn : float               rad/s
    paper : tuple of 6 float         the paper's gains, :data:`GAIN_UNITS` order
    zn : tuple of 6 float            ZN gains: distance from ``distance``, heading from ``heading_turning``
    """

    distance: UltimateGain
    heading_straight: UltimateGain
    heading_turning: UltimateGain
    omega_turn: float
    paper: tuple
    zn: tuple

    def rows(self) -> list[dict]:
        """``{"gain", "unit", "paper", "zn", "ratio"}`` per gain (``ratio`` = paper / ZN)."""
        return [{"gain": name, "unit": unit, "paper": p, "zn": z, "ratio": p / z}
                for (name, unit), p, z in zip(GAIN_UNITS, self.paper, self.zn, strict=True)]  # fmt: skip


def zn_comparison(A: np.ndarray, B: np.ndarray, gains, ts: float, robot: RobotParams,
                  omega_turn: float) -> ZNComparison:  # fmt: skip
    """Ultimate gains and periods of the sampled distance and heading plants and the classic ZN
    gains they give (:func:`ultimate_gain`, :func:`ziegler_nichols`), beside ``gains``.

    At straight swimming no proportional gain stabilises the heading (the yaw damping has zero
    slope at ``omega = 0``), so the heading's ZN gains come from the plant linearised at a steady
    turn rate ``omega_turn`` (rad/s, :func:`turn_rate_damping`). Raises ``ValueError`` if the
    distance plant or the turning heading plant has no ultimate gain.
    """
    import control

    distance = ultimate_gain(control.c2d(pid_plants(A, B)[0], ts, "zoh"))
    straight = ultimate_gain(heading_plant(A, B, ts))
    turning = ultimate_gain(heading_plant(A, B, ts, turn_rate_damping(robot, omega_turn)))
    for name, ug in (("distance", distance), (f"heading at {omega_turn} rad/s", turning)):
        if ug.k_u is None or ug.period_u is None:
            raise ValueError(f"zn_comparison: the {name} plant has no ultimate gain")
    zn = (*ziegler_nichols(distance.k_u, distance.period_u), *ziegler_nichols(turning.k_u, turning.period_u))
    paper = (*gains.channel(1), *gains.channel(2))
    return ZNComparison(distance, straight, turning, float(omega_turn), paper, zn)


@dataclass(frozen=True)
class LimitCycle:
    """The heading loop's limit cycle: describing-function prediction and the averaged model.

    Attributes
    ----------
    stabilising_damping : float  1/s, :func:`stabilising_yaw_damping` of the linear loop
    predicted : float            rad/s, yaw-rate amplitude where the describing function gives it
    simulated : float            rad/s, ``sqrt(2) x RMS`` of the simulated yaw rate after ``settle``
    peak : float                 rad/s, its largest magnitude after ``settle``
    trajectory : Trajectory      the averaged-model closed loop (PID, one command per beat)
    """

    stabilising_damping: float
    predicted: float
    simulated: float
    peak: float
    trajectory: Trajectory


def limit_cycle(robot: RobotParams, controller, point: SwimmingPoint, A: np.ndarray, B: np.ndarray,
                gains, ts: float = 1.0, steps: int = 60, settle: float = 20.0,
                start: tuple[float, float] = (0.7, 0.6), ahead: float = 0.2,
                heading_error: float = 0.05) -> LimitCycle:  # fmt: skip
    """Predict the heading loop's limit cycle and check it on the nonlinear averaged model (10).

    Prediction: the linear loop (``A, B`` at ``point``, ``gains``, sampled at ``ts`` s) is stable
    once the yaw damping exceeds ``d* =`` :func:`stabilising_yaw_damping`, so the oscillation
    settles where the describing function of ``c4 omega|omega|`` equals ``d*``
    (:func:`limit_cycle_amplitude`). Check: ``controller`` (e.g. a fresh
    :class:`fishlab.control.PID`) follows a point ``ahead`` m in front of the robot moving at
    ``point.speed`` along X from ``start`` (m), the robot starting on the line with a
    ``heading_error`` (rad), for ``steps`` beats (:func:`closed_loop_averaged`); the simulated
    amplitude is the sinusoid's with the same RMS over ``t > settle`` s.
    """
    d_star = stabilising_yaw_damping(A, B, gains, ts)
    ref = piecewise_reference([(0.0, point.speed, 0.0)], psi0=0.0, start=start, duration=float(steps) * ts)
    x0 = [start[0] - ahead, start[1], heading_error, point.speed, 0.0, 0.0]
    traj, _, _ = closed_loop_averaged(controller, robot, ref, x0, steps)
    late = traj.x[traj.t > settle, 5]
    if late.size < 2:
        raise ValueError(f"limit_cycle: nothing simulated after settle = {settle} s")
    return LimitCycle(d_star, limit_cycle_amplitude(robot, d_star), math.sqrt(2.0) * float(late.std()),
                      float(np.abs(late).max()), traj)  # fmt: skip


@dataclass(frozen=True)
class StraightRun:
    """A controller on the averaged model along a straight reference (:func:`straight_line_run`).

    Attributes
    ----------
    reference : Reference
    trajectory : Trajectory        every integration step
    times : ndarray (steps + 1,)   sample times in s
    samples : ndarray (steps + 1, 6)  the state at each sample
    position_error : ndarray       m, at the samples (:func:`fishlab.metrics.position_error`)
    heading_error : ndarray        rad, at the samples (:func:`fishlab.metrics.orientation_error`)
    history : dict                 the controller's ``history_array()`` (empty if it has none)
    """

    reference: Reference
    trajectory: Trajectory
    times: np.ndarray
    samples: np.ndarray
    position_error: np.ndarray
    heading_error: np.ndarray
    history: dict


def straight_line_run(controller, robot: RobotParams, speed: float, heading: float, state0, steps: int,
                      start: tuple[float, float] = (1.0, 0.6)) -> StraightRun:  # fmt: skip
    """Run ``controller`` on the averaged model along the straight reference of surge speed
    ``speed`` (m/s, negative: backward) and heading ``heading`` (rad) from ``start`` (m), one
    command per beat for ``steps`` beats from ``state0`` (:func:`closed_loop_averaged`)."""
    duration = float(steps) * robot.period
    ref = piecewise_reference([(0.0, speed, 0.0)], psi0=heading, start=start, duration=duration)
    traj, _, samples = closed_loop_averaged(controller, robot, ref, np.asarray(state0, dtype=float), steps)
    times = np.arange(steps + 1, dtype=float) * robot.period
    pose = ref.pose(times)
    history = controller.history_array() if hasattr(controller, "history_array") else {}
    return StraightRun(ref, traj, times, samples, position_error(samples[:, :2], pose[:, :2]),
                       orientation_error(samples[:, 2], pose[:, 2]), history)  # fmt: skip
