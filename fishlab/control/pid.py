"""The PID baseline of the paper (section IV-B), as a :class:`~fishlab.control.common.Controller`.

The design, exactly as the paper describes it
---------------------------------------------
Let ``r_vec = (X_r - X, Y_r - Y)`` point from the robot's centre to the reference point.

* ``r_e = |r_vec|`` (m) is the distance error; PID 1 turns it into ``u_p1 = gamma_AR + gamma_AL``.
* ``phi_e`` (rad) is "the angle between the heading psi and the line connecting (X, Y) to
  (X_r, Y_r)"; PID 2 turns it into ``u_p2 = gamma_AR - gamma_AL``.
* ``gamma_AR = (u_p1 + u_p2) / 2``, ``gamma_AL = (u_p1 - u_p2) / 2``.
* ``zeta_f = zeta_f,max`` when the projection ``r_vec . x_hat`` on the body x axis is positive
  (the point is ahead: swim forward), ``zeta_f,min`` when it is negative (the point is behind:
  swim backward). A projection of exactly zero counts as ahead.
* Both amplitudes are saturated to ``[0, gamma_A,max]`` (``RobotParams.amplitude_max``).

When the point is behind the robot (``backward="mirror"``, the default)
-----------------------------------------------------------------------
The paper switches to ``zeta_f,min`` "so that the robot can swim backward toward the trajectory".
Two facts decide how the orientation loop must then read:

1. The paper's ``phi_e`` is the angle between a direction (the heading) and a *line*; a line has
   no arrow, so that angle lies in ``[-pi/2, pi/2]``. With the point behind, it is the angle
   between the line and the robot's backward axis (its tail): ``phi_e = atan2(-y_b, -x_b)`` where
   ``(x_b, y_b)`` is ``r_vec`` in the body frame. Driving it to zero points the tail at the
   reference point, which is what "swim backward toward the trajectory" needs, and it keeps
   ``phi_e`` small and continuous while the robot tracks a point behind it (the paper's reference
   swims backward for its first 150 s with ``psi_r = pi``).
2. With ``zeta_f < 1`` the fins' mean thrust reverses (the factor ``zeta^2 - 1`` of eq. 11, 13), so
   the yaw moment of ``gamma_AR - gamma_AL > 0`` reverses too. Seen from the tail (the swimming
   direction) the robot's right fin is the swimmer's left fin, so the same PID 2 law in the
   swimming frame reads ``u_p2 = gamma_AL - gamma_AR``. Without this swap the orientation loop
   would be positive feedback whenever the robot swims backward.

Together: ``gamma_AR - gamma_AL = s u_p2`` with ``s = +1`` ahead and ``s = -1`` behind. This is
the paper's design applied in the frame of the direction the robot swims; it is the
interpretation under which the paper's statement "Ensuring that the pair (r_e, phi_e) converges
to zero implies that the trajectory tracking goal is achieved" holds in both regimes.

``backward="literal"`` keeps the other reading for comparison: ``phi_e = atan2(y_b, x_b)`` in
``(-pi, pi]`` (the angle to the *ray* towards the point) and ``s = +1`` always. With the point
behind, the two sign reversals (``phi_e`` near ``+-pi`` and the reversed fin moment) cancel, so
the loop also turns the tail towards the point, but its equilibrium sits at the wrap-around
``phi_e = +-pi`` where ``K_P2 phi_e`` jumps by ``2 pi K_P2``: the heading loop becomes a relay
that saturates the fins every sample (notebook 05 shows both).

Discretisation, derivative and anti-windup
------------------------------------------
Each PID runs at the control sample ``t_s = sample_time`` (1 s in the paper), position form:

    I_k = I_{k-1} + t_s e_k,     D_k = (e_k - e_{k-1}) / t_s  (D_0 = 0),
    u_k = K_P e_k + K_I I_k + K_D D_k,

i.e. ``C(z) = K_P + K_I t_s z/(z - 1) + K_D (z - 1)/(t_s z)``
(:func:`fishlab.control.pid_analysis.pid_transfer_function` builds it for the linear analysis).
The derivative acts on the *error*: both errors are built from reference and measurement together
and their set-point is zero, so there is no separate set-point to keep out of the derivative;
the first sample after :meth:`PID.reset` has no derivative kick.

Anti-windup (``anti_windup="clamp"``, default) is *conditional integration* (clamping) on the
realised command: after saturating the amplitudes, the realised ``v_p1 = gamma_AR + gamma_AL`` and
``v_p2 = s (gamma_AR - gamma_AL)`` are compared with the demands; if channel ``i`` is saturated
(``u_i != v_i``) and its error pushes further into saturation (``(u_i - v_i) e_i > 0``) its
integrator is held at the previous value and the command is recomputed with the held value.
Note that ``r_e >= 0``, so the integrator of PID 1 can only grow; clamping is what bounds it.
``anti_windup="none"`` integrates always (for comparison).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np

from fishlab.config import Bound, check_bounds, schema_keys
from fishlab.control.common import FinCommand
from fishlab.params import ParameterError, RobotParams, data_path, load_toml_table
from fishlab.reference import ReferenceSample

__all__ = ["PID", "PIDGains", "PIDRecord", "pid_errors"]

_GAINS_SCHEMA: dict[str, dict[str, str]] = {
    "distance": {"kp": "KP1", "ki": "KI1", "kd": "KD1"},
    "heading": {"kp": "KP2", "ki": "KI2", "kd": "KD2"},
}
_GAIN_SOURCE = {name: (sec, key) for sec, keys in _GAINS_SCHEMA.items() for key, name in keys.items()}
# Plausibility bound of every gain (SI, rad; checked by from_toml after __post_init__).
_GAIN_BOUNDS = {name: Bound(0, 1000) for keys in _GAINS_SCHEMA.values() for name in keys.values()}

_BACKWARD_MODES = ("mirror", "literal")
_ANTI_WINDUP = ("clamp", "none")


@dataclass(frozen=True)
class PIDGains:
    """Gains of the two PID loops of section IV-B (validated: finite and >= 0).

    Attributes (SI, angles in rad)
    ------------------------------
    KP1 : rad/m        distance r_e (m) -> u_p1 = gamma_AR + gamma_AL (rad)
    KP2 : rad/rad      orientation error phi_e (rad) -> u_p2 = gamma_AR - gamma_AL (rad)
    KI1 : rad/(m s)    KI2 : 1/s
    KD1 : rad s/m      KD2 : s
    source : str       where the values came from (used in error messages)
    """

    KP1: float
    KP2: float
    KI1: float
    KI2: float
    KD1: float
    KD2: float
    source: str = "<PIDGains>"

    def __post_init__(self):
        for f in fields(self):
            if f.name == "source":
                continue
            value = getattr(self, f.name)
            sec, key = _GAIN_SOURCE[f.name]
            if not isinstance(value, int | float) or isinstance(value, bool) or not math.isfinite(value):
                raise ParameterError(
                    f"{self.source}: [{sec}] {key} ({f.name}) = {value!r} must be a finite number"
                )
            if value < 0:
                raise ParameterError(f"{self.source}: [{sec}] {key} ({f.name}) = {value!r} must be >= 0")

    @classmethod
    def from_toml(cls, path) -> PIDGains:
        """Load and validate a gains file laid out like ``data/pid.toml``."""
        values = load_toml_table(Path(path), _GAINS_SCHEMA)
        gains = cls(**values, source=str(path))
        where = {name: f"{place} ({name})" for name, place in schema_keys(_GAINS_SCHEMA).items()}
        check_bounds(path, values, _GAIN_BOUNDS, where)
        return gains

    @classmethod
    def paper(cls) -> PIDGains:
        """The paper's gains (section IV-B), from ``data/pid.toml``."""
        return cls.from_toml(data_path("pid.toml"))

    def channel(self, which: int) -> tuple[float, float, float]:
        """``(K_P, K_I, K_D)`` of PID 1 (``which=1``, distance) or PID 2 (``which=2``, heading)."""
        if which == 1:
            return (self.KP1, self.KI1, self.KD1)
        if which == 2:
            return (self.KP2, self.KI2, self.KD2)
        raise ValueError(f"PIDGains.channel: which must be 1 or 2, got {which!r}")


def pid_errors(
    measured_state, X_r: float, Y_r: float, backward: str = "mirror"
) -> tuple[float, float, float]:
    """The PID's error signals of section IV-B.

    Parameters
    ----------
    measured_state : array_like, shape (6,)
        ``(X, Y, psi, v_cx, v_cy, omega_z)``; only ``X, Y`` (m) and ``psi`` (rad) are used.
    X_r, Y_r : float
        Reference point in m.
    backward : {"mirror", "literal"}
        How ``phi_e`` reads when the point is behind (module docstring).

    Returns
    -------
    r_e : float
        Distance to the reference point in m (>= 0).
    phi_e : float
        Orientation error in rad, in ``[-pi/2, pi/2]`` for "mirror", ``(-pi, pi]`` for "literal";
        ``phi_e = 0`` when ``r_e = 0``. Positive means the line to the point lies counter-clockwise
        of the swimming direction.
    projection : float
        ``r_vec . x_hat`` in m (> 0: the point is ahead).

    Raises
    ------
    ValueError
        For a non-finite state or reference, or coordinates so large that the distance overflows.
    """
    x = np.asarray(measured_state, dtype=float)
    if x.shape != (6,) or not np.all(np.isfinite(x)):
        raise ValueError(
            f"measured_state must be 6 finite numbers (X, Y, psi, vx, vy, omega), got {measured_state!r}"
        )
    if backward not in _BACKWARD_MODES:
        raise ValueError(f"backward must be one of {_BACKWARD_MODES}, got {backward!r}")
    X_r, Y_r = float(X_r), float(Y_r)
    if not (math.isfinite(X_r) and math.isfinite(Y_r)):
        raise ValueError(f"reference point ({X_r!r}, {Y_r!r}) must be finite")
    dX, dY = X_r - float(x[0]), Y_r - float(x[1])
    r_e = math.hypot(dX, dY)
    if not math.isfinite(r_e):
        raise ValueError(f"distance to the reference point overflows (dX={dX!r}, dY={dY!r})")
    c, s = math.cos(float(x[2])), math.sin(float(x[2]))
    x_b = dX * c + dY * s  # projection on the body x axis
    y_b = -dX * s + dY * c  # component along the body y axis (left)
    if r_e == 0.0:
        return 0.0, 0.0, 0.0
    if backward == "mirror" and x_b < 0.0:
        phi_e = math.atan2(-y_b, -x_b)
    else:
        phi_e = math.atan2(y_b, x_b + 0.0)  # + 0.0 turns -0.0 into 0.0 (atan2(0, -0) = pi)
    return r_e, phi_e, x_b


@dataclass(frozen=True)
class PIDRecord:
    """What one :meth:`PID.step` saw and did (for plots and logs).

    Attributes
    ----------
    t : float                   s
    r_e, phi_e : float          m, rad (errors fed to PID 1 and PID 2)
    projection : float          m, ``r_vec . x_hat`` (its sign picks zeta_f)
    u_p1, u_p2 : float          rad, the PIDs' demands before saturation
    gamma_AR, gamma_AL : float  rad, the commanded (saturated) amplitudes
    zeta : float                the commanded zeta_f
    saturated_right, saturated_left : bool
        The unsaturated amplitude ``(u_p1 +- s u_p2)/2`` lay outside ``[0, gamma_A,max]``.
    held_1, held_2 : bool       the anti-windup held integrator 1 / 2 at this step
    integral_1, integral_2 : float  integrator states after the step (m s, rad s)
    """

    t: float
    r_e: float
    phi_e: float
    projection: float
    u_p1: float
    u_p2: float
    gamma_AR: float
    gamma_AL: float
    zeta: float
    saturated_right: bool
    saturated_left: bool
    held_1: bool
    held_2: bool
    integral_1: float
    integral_2: float


class PID:
    """The paper's PID baseline (section IV-B), one call of :meth:`step` per control sample.

    Parameters
    ----------
    robot : RobotParams
        Supplies the bounds ``gamma_A in [0, amplitude_max]`` and ``zeta_min``, ``zeta_max``.
    gains : PIDGains, optional
        Default :meth:`PIDGains.paper`.
    sample_time : float
        Control sample ``t_s`` in s (paper: 1 s); the PIDs are discretised at it.
    anti_windup : {"clamp", "none"}
        Conditional integration on the realised command (default) or none (module docstring).
    backward : {"mirror", "literal"}
        Reading of ``phi_e`` and of ``u_p2`` when the point is behind (module docstring).

    Attributes
    ----------
    history : list of PIDRecord
        One record per step since the last :meth:`reset`.
    solve_times : list of float
        Wall-clock seconds spent in each step (same as ``FinCommand.solve_time``).
    """

    def __init__(
        self,
        robot: RobotParams,
        gains: PIDGains | None = None,
        sample_time: float = 1.0,
        anti_windup: str = "clamp",
        backward: str = "mirror",
    ):
        if not isinstance(robot, RobotParams):
            raise ValueError(f"robot must be a RobotParams, got {type(robot).__name__}")
        gains = PIDGains.paper() if gains is None else gains
        if not isinstance(gains, PIDGains):
            raise ValueError(f"gains must be a PIDGains, got {type(gains).__name__}")
        if not isinstance(sample_time, int | float) or not math.isfinite(sample_time) or sample_time <= 0:
            raise ValueError(f"sample_time = {sample_time!r} s must be a finite number > 0")
        if anti_windup not in _ANTI_WINDUP:
            raise ValueError(f"anti_windup must be one of {_ANTI_WINDUP}, got {anti_windup!r}")
        if backward not in _BACKWARD_MODES:
            raise ValueError(f"backward must be one of {_BACKWARD_MODES}, got {backward!r}")
        self.robot = robot
        self.gains = gains
        self.sample_time = float(sample_time)
        self.anti_windup = anti_windup
        self.backward = backward
        self.history: list[PIDRecord] = []
        self.solve_times: list[float] = []
        self.reset()

    def reset(self) -> None:
        """Zero both integrators, forget the previous errors, clear history and solve times."""
        self._integral = [0.0, 0.0]
        self._previous: list[float | None] = [None, None]
        self.history.clear()
        self.solve_times.clear()

    @property
    def integrals(self) -> tuple[float, float]:
        """Integrator states ``(I_1, I_2)`` in m s and rad s."""
        return (self._integral[0], self._integral[1])

    def _allocate(self, u1: float, u2: float, sign: float):
        """Amplitudes from ``(u_p1, u_p2)``, saturated; also the realised ``(v_p1, v_p2)``."""
        amax = self.robot.amplitude_max
        raw_R = 0.5 * (u1 + sign * u2)
        raw_L = 0.5 * (u1 - sign * u2)
        if not (math.isfinite(raw_R) and math.isfinite(raw_L)):
            raise ValueError(f"PID: command overflowed (u_p1={u1!r}, u_p2={u2!r})")
        g_R = min(max(raw_R, 0.0), amax)
        g_L = min(max(raw_L, 0.0), amax)
        sat_R = g_R != raw_R
        sat_L = g_L != raw_L
        return g_R, g_L, g_R + g_L, sign * (g_R - g_L), sat_R, sat_L

    def step(self, t: float, measured_state, reference: ReferenceSample) -> FinCommand:
        """Fin command for the next fin beat (section IV-B).

        Parameters
        ----------
        t : float
            Time in s (recorded; the PIDs assume one call per ``sample_time``).
        measured_state : array_like, shape (6,)
            Estimated ``(X, Y, psi, v_cx, v_cy, omega_z)``.
        reference : ReferenceSample
            Only ``X_r, Y_r`` are used.

        Returns
        -------
        FinCommand
            Amplitudes in ``[0, amplitude_max]`` rad, ``zeta`` either ``zeta_min`` or ``zeta_max``.
        """
        start = time.perf_counter()
        if not isinstance(reference, ReferenceSample):
            raise ValueError(f"reference must be a ReferenceSample, got {type(reference).__name__}")
        if not isinstance(t, int | float) or not math.isfinite(t):
            raise ValueError(f"t = {t!r} must be a finite number")
        r_e, phi_e, projection = pid_errors(measured_state, reference.X_r, reference.Y_r, self.backward)
        ahead = projection >= 0.0
        sign = 1.0 if (ahead or self.backward == "literal") else -1.0
        zeta = self.robot.zeta_max if ahead else self.robot.zeta_min
        ts = self.sample_time
        errors = (r_e, phi_e)
        gains = (self.gains.channel(1), self.gains.channel(2))
        deriv = [
            0.0 if prev is None else (e - prev) / ts for e, prev in zip(errors, self._previous, strict=True)
        ]
        trial = [self._integral[i] + ts * errors[i] for i in range(2)]

        def demand(integrals):
            return [
                gains[i][0] * errors[i] + gains[i][1] * integrals[i] + gains[i][2] * deriv[i]
                for i in range(2)
            ]

        u = demand(trial)
        g_R, g_L, v1, v2, sat_R, sat_L = self._allocate(u[0], u[1], sign)
        held = [False, False]
        if self.anti_windup == "clamp" and (sat_R or sat_L):  # (u - v is rounding noise otherwise)
            realised = (v1, v2)
            for i in range(2):
                if gains[i][1] > 0.0 and (u[i] - realised[i]) * errors[i] > 0.0:
                    held[i] = True
                    trial[i] = self._integral[i]
            if any(held):
                u = demand(trial)
                g_R, g_L, v1, v2, sat_R, sat_L = self._allocate(u[0], u[1], sign)
        self._integral = trial
        self._previous = [r_e, phi_e]
        elapsed = time.perf_counter() - start
        self.solve_times.append(elapsed)
        self.history.append(
            PIDRecord(
                float(t),
                r_e,
                phi_e,
                projection,
                u[0],
                u[1],
                g_R,
                g_L,
                zeta,
                sat_R,
                sat_L,
                held[0],
                held[1],
                trial[0],
                trial[1],
            )
        )
        return FinCommand(g_R, g_L, zeta, elapsed)

    def history_array(self) -> dict[str, np.ndarray]:
        """:attr:`history` as arrays, one per :class:`PIDRecord` field (for plots and logs)."""
        names = [f.name for f in fields(PIDRecord)]
        return {name: np.array([getattr(rec, name) for rec in self.history]) for name in names}
