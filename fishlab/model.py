"""The plant ("original model", eq. 7) and the averaged model (eq. 10) of the robot.

State vector (both models): ``x = (X, Y, psi, v_cx, v_cy, omega_z)`` in m, m, rad, m/s, m/s,
rad/s; ``(X, Y)`` and ``psi`` are inertial, the velocities body-fixed.

The plant is the complete blade-element model of docs/design.md, decision 4. For a fin with mirror
sign ``sigma`` (-1 right, +1 left; see :func:`fishlab.fins.side_sign`) at angle ``g``:
span point ``p(r) = (0, sigma C_p) + r (cos g, sigma sin g)``, normal ``n = (sin g, -sigma cos g)``,
and the element's normal velocity relative to the water

    w(r) = (V_b + omega x p(r)) . n - r gdot = a + b r,
    a = v_x sin g - sigma (v_y cos g + omega C_p sin g),   b = -sigma omega - gdot.

The water's force is ``dF = -(rho lambda D_p / 2) w|w| dr n`` with moment ``p x dF``; since ``w``
is linear in ``r`` the span integrals are evaluated in closed form (piecewise polynomials split
at the root of ``w``), exact to rounding. The paper's "blade element theory [16]" does not say
whether ``w`` includes the body's own motion ``V_b + omega x p(r)``; (11)-(13) are the averages of
the form without it (decision 3). ``blade="full"`` (the default, decision 4) includes it;
``blade="reduced"`` (:data:`BLADE_MODELS`) drops it, ``w(r) = -r gdot`` (``a = 0``, ``b = -gdot``),
keeping the fin's own rotation and the inertial reaction: the two forms agree with the body at
rest, and the reduced plant's fin loads do not depend on the body's velocity. The fin's inertial reaction is
``-m_p`` times the acceleration of its centre of mass ``p(S_p/2)`` relative to the body, with
moment ``p(S_p/2) x F - I_c sigma gddot`` (``I_c = m_p S_p^2 / 12``, a thin plate); its coupling
with the body's rotation (centripetal and Coriolis terms) and the fin's added mass are
neglected. Its exact cycle average is zero.

Two parts of the physical set-up that eq. (7) leaves out are optional in the plant
(docs/design.md, decision 9; parameters in ``data/plant.toml``):

* **Tank walls** (:class:`WallParams`): the robot swims "in a 2.3 m by 1.2 m enclosed area"
  (section IV-A). The body's footprint, fins included (``C_p + S_p <= L/2``), lies inside the
  circle of radius ``R = L/2`` (half the body length) about its centre. A wall whose distance
  ``d`` from the centre is less than ``R`` pushes along its inward normal ``n`` with the
  penalty force ``F_n = max(0, k (R - d) - c v.n)`` (a stiff spring-damper: it stops the
  normal velocity within a fraction of a second and cannot pull) and rubs along the wall with
  ``F_t = -mu F_n tanh(v_t / v_f)`` at the contact point ``-R n`` (regularised Coulomb
  friction, ``v_t`` the contact point's tangential velocity, the body's rotation included),
  whose moment about the centre is ``-R F_t``.
* **Servos** (:class:`ServoParams`): each fin is driven by a HS-5086WP servo (section IV-A)
  whose angle ``g_s`` follows the commanded angle ``g_c(t)`` of eq. (9) as a rate-limited
  tracker, ``dg_s/dt = sat(dg_c/dt + K (g_c - g_s), +-omega_max)``. When eq. (9) is slower than
  ``omega_max`` and ``g_s = g_c`` the servo reproduces eq. (9) exactly; when eq. (9) is faster,
  or jumps (a beat restarting at phase 0 with a new amplitude starts at ``gamma_0 - gamma_A``,
  not where the previous beat ended), the fin slews at ``omega_max``. The two servo angles are
  two more integrated states; the fin loads use ``g_s`` and its rate and acceleration.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numba
import numpy as np

from fishlab.config import Bound, check_bounds, schema_keys
from fishlab.fins import _kinematics, averaged_fin_forces, side_sign
from fishlab.params import FinBeat, ParameterError, RobotParams, data_path, load_toml_table

__all__ = [
    "BLADE_MODELS",
    "DT_MAX",
    "BeatPair",
    "ServoParams",
    "WallParams",
    "Scaling",
    "Trajectory",
    "UnitScaling",
    "angle_of_attack",
    "averaged_rhs",
    "body_terms",
    "check_blade",
    "fin_inputs",
    "fin_load",
    "plant_cycle_average",
    "plant_rhs",
    "simulate_averaged",
    "simulate_plant",
    "inside_tank",
    "wall_contact_time",
]

#: Largest RK4 step of the plant integrator in s (steps are also aligned with stroke switches).
DT_MAX = 2.5e-3
#: The blade element's normal velocity (module docstring): ``"full"`` includes the body's motion
#: ``V_b + omega x p(r)`` (docs/design.md, decision 4; the default), ``"reduced"`` only the fin's
#: own rotation ``-r gdot`` (the form (11)-(13) average, decision 3).
BLADE_MODELS = ("full", "reduced")


@dataclass(frozen=True)
class BeatPair:
    """The two fins' beat patterns for one fin-beat period (same ``period`` for both)."""

    right: FinBeat
    left: FinBeat

    def __post_init__(self):
        if not isinstance(self.right, FinBeat) or not isinstance(self.left, FinBeat):
            raise ParameterError("BeatPair: right and left must be FinBeat instances")
        if abs(self.right.period - self.left.period) > 1e-12:
            raise ParameterError(
                f"BeatPair: right period {self.right.period} s != left period {self.left.period} s"
            )

    @property
    def period(self) -> float:
        """Fin-beat period ``T_p`` in s."""
        return self.right.period

    @classmethod
    def still(cls, robot: RobotParams) -> BeatPair:
        """Both fins held at the bias angle (no actuation)."""
        beat = robot.beat(0.0, 1.0)
        return cls(beat, beat)

    @classmethod
    def single(
        cls, robot: RobotParams, amplitude: float, zeta: float, side: str = "right", check: bool = True
    ) -> BeatPair:
        """Single-fin turning (section IV-A): the ``side`` fin beats with ``amplitude`` (rad) and
        ``zeta``, the other fin is still at the bias ``gamma_0``.

        With ``check`` (default) raises ``ParameterError`` if the beat leaves the robot's servo
        range or the section IV-B bounds (:meth:`fishlab.params.RobotParams.check_beat`); pass
        ``check=False`` for a command read back from a log (rounded to 10 digits, it may exceed a
        bound by 1e-11). Raises ``ValueError`` for a ``side`` other than ``"right"``, ``"left"``.
        """
        if side not in ("right", "left"):
            raise ValueError(f"BeatPair.single: side = {side!r} must be 'right' or 'left'")
        beat, still = robot.beat(amplitude, zeta), robot.beat(0.0, 1.0)
        if check:
            robot.check_beat(beat, f"{side} fin")
        return cls(beat, still) if side == "right" else cls(still, beat)


# --- tank walls and servos (decision 9, data/plant.toml) ---------------------------------
_PLANT_SCHEMA: dict[str, dict[str, str]] = {
    "walls": {
        "stiffness": "stiffness",
        "damping_ratio": "damping_ratio",
        "friction": "friction",
        "friction_speed": "friction_speed",
    },
    "servo": {
        "supply_voltage": "supply_voltage",
        "seconds_per_60deg_at_4v8": "time_4v8",
        "seconds_per_60deg_at_6v0": "time_6v0",
        "tracking_gain": "tracking_gain",
    },
}
_PLANT_SOURCE = {name: (sec, key) for sec, keys in _PLANT_SCHEMA.items() for key, name in keys.items()}
#: The servo's rated supply range (V); its datasheet gives the speed at both ends.
SERVO_VOLTAGE_RANGE = (4.8, 6.0)


# Plausibility bounds in the file's units; the tracking gain also keeps the plant's RK4 step
# (DT_MAX = 2.5 ms) stable (K DT_MAX < 2.78).
_PLANT_BOUNDS = {
    "stiffness": Bound(0, 1e4, "N/m", lo_open=True), "damping_ratio": Bound(0, 5),
    "friction": Bound(0, 2), "friction_speed": Bound(0, 1, "m/s", lo_open=True),
    "supply_voltage": Bound(0, 12, "V", lo_open=True), "time_4v8": Bound(0, 5, "s", lo_open=True),
    "time_6v0": Bound(0, 5, "s", lo_open=True), "tracking_gain": Bound(0, 1000, "1/s", lo_open=True),
}  # fmt: skip


def _plant_file(path=None) -> tuple[dict[str, float], str]:
    path = data_path("plant.toml") if path is None else path
    values = load_toml_table(path, _PLANT_SCHEMA)
    check_bounds(path, values, _PLANT_BOUNDS, schema_keys(_PLANT_SCHEMA))
    return values, str(path)


def _plant_fail(source: str, name: str, value, bound: str):
    sec, key = _PLANT_SOURCE[name]
    raise ParameterError(f"{source}: [{sec}] {key} = {value!r} {bound}")


@dataclass(frozen=True)
class WallParams:
    """The tank's walls as a penalty contact on the body's circle (module docstring).

    Attributes
    ----------
    x_min, x_max, y_min, y_max : float
        The enclosed area in m (tank frame: ``[0, L] x [0, W]``, ``data/camera.toml`` [tank]).
    radius : float
        m, contact circle about the body's centre (half the body length).
    stiffness : float
        N/m, ``k``.
    damping : float
        N s/m, ``c``.
    friction : float
        ``mu`` (-).
    friction_speed : float
        m/s, ``v_f`` of the ``tanh`` regularisation.
    source : str
    """

    x_min: float
    x_max: float
    y_min: float
    y_max: float
    radius: float
    stiffness: float
    damping: float
    friction: float
    friction_speed: float
    source: str = "<WallParams>"

    def __post_init__(self):
        values = [self.x_min, self.x_max, self.y_min, self.y_max, self.radius, self.stiffness,
                  self.damping, self.friction, self.friction_speed]  # fmt: skip
        if not all(isinstance(v, int | float) and math.isfinite(v) for v in values):
            raise ParameterError(f"{self.source}: wall parameters must be finite numbers, got {values!r}")
        if not (self.radius > 0 and self.x_max - self.x_min > 2 * self.radius
                and self.y_max - self.y_min > 2 * self.radius):  # fmt: skip
            raise ParameterError(f"{self.source}: the contact circle (radius {self.radius} m) must fit in "
                                 f"the tank [{self.x_min}, {self.x_max}] x [{self.y_min}, {self.y_max}] m")
        if self.stiffness <= 0 or self.damping < 0 or self.friction < 0 or self.friction_speed <= 0:
            raise ParameterError(f"{self.source}: wall stiffness and friction_speed must be > 0, damping "
                                 f"and friction >= 0")

    @classmethod
    def default(cls, robot: RobotParams, tank=None, path=None) -> WallParams:
        """Walls of ``data/plant.toml`` [walls] around the tank ``(L, W)`` in m (default: the
        tank of ``data/camera.toml``, through :meth:`fishlab.settings.ExperimentConfig.default`).

        ``radius = body_length / 2``; ``damping = 2 damping_ratio sqrt(k m1)`` (N s/m).
        """
        values, source = _plant_file(path)
        k, zeta, mu, vf = (values[n] for n in ("stiffness", "damping_ratio", "friction", "friction_speed"))
        for name, bound in (("stiffness", k > 0), ("friction_speed", vf > 0)):
            if not bound:
                _plant_fail(source, name, values[name], "must be > 0")
        for name in ("damping_ratio", "friction"):
            if values[name] < 0:
                _plant_fail(source, name, values[name], "must be >= 0")
        if tank is None:
            from fishlab.settings import ExperimentConfig

            cfg = ExperimentConfig.default()
            tank = (cfg.tank_length, cfg.tank_width)
        length, width = (float(v) for v in tank)
        return cls(0.0, length, 0.0, width, 0.5 * robot.body_length, k, 2.0 * zeta * math.sqrt(k * robot.m1),
                   mu, vf, source)  # fmt: skip

    def vector(self) -> np.ndarray:
        """The kernel's parameter vector (last entry 1: walls on)."""
        return np.array([self.x_min, self.x_max, self.y_min, self.y_max, self.radius, self.stiffness,
                         self.damping, self.friction, self.friction_speed, 1.0])  # fmt: skip


_NO_WALLS = np.zeros(10)


@dataclass(frozen=True)
class ServoParams:
    """The fin servos' rate limit (HS-5086WP, section IV-A) and tracking gain.

    Attributes
    ----------
    rate_limit : float
        rad/s, ``omega_max``: 60 deg over the datasheet's no-load time at ``supply_voltage``.
    tracking_gain : float
        1/s, ``K``: how fast the servo closes an angle error when not rate limited.
    supply_voltage : float
        V.
    source : str
    """

    rate_limit: float
    tracking_gain: float
    supply_voltage: float = float("nan")
    source: str = "<ServoParams>"

    def __post_init__(self):
        for name in ("rate_limit", "tracking_gain"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ParameterError(f"{self.source}: ServoParams.{name} = {value!r} must be a number > 0")

    @classmethod
    def default(cls, path=None, supply_voltage: float | None = None) -> ServoParams:
        """``data/plant.toml`` [servo]: the datasheet's time per 60 deg at 4.8 V and 6.0 V,
        interpolated linearly at ``supply_voltage`` (V, in the rated 4.8-6.0 V; default the
        file's)."""
        values, source = _plant_file(path)
        for name in ("time_4v8", "time_6v0", "tracking_gain"):
            if not values[name] > 0:
                _plant_fail(source, name, values[name], "must be > 0")
        volts = values["supply_voltage"] if supply_voltage is None else float(supply_voltage)
        lo, hi = SERVO_VOLTAGE_RANGE
        if not lo <= volts <= hi:
            _plant_fail(source, "supply_voltage", volts, f"must lie in the servo's rated range [{lo}, {hi}]")
        seconds = values["time_4v8"] + (volts - lo) / (hi - lo) * (values["time_6v0"] - values["time_4v8"])
        return cls(math.radians(60.0) / seconds, values["tracking_gain"], volts, source)

    def vector(self) -> np.ndarray:
        """The kernel's parameter vector (last entry 1: servo model on)."""
        return np.array([self.rate_limit, self.tracking_gain, 1.0])


_NO_SERVO = np.zeros(3)


def inside_tank(xy, walls: WallParams, margin: float = 0.0) -> np.ndarray:
    """Boolean array: the centres ``xy`` (..., 2) in m lie inside the tank shrunk by ``margin`` m."""
    xy = np.asarray(xy, dtype=float)
    X, Y = xy[..., 0], xy[..., 1]
    return ((X >= walls.x_min + margin) & (X <= walls.x_max - margin)
            & (Y >= walls.y_min + margin) & (Y <= walls.y_max - margin))  # fmt: skip


def wall_contact_time(t, x, walls: WallParams) -> float:
    """Time in s during which the body's contact circle overlaps a wall.

    ``t`` (n,) s and ``x`` (n, >= 2) states of a trajectory (every integration step); each interval
    ``[t_i, t_i+1)`` counts when the circle overlaps a wall at ``t_i`` (a left Riemann sum, exact
    to one step).
    """
    t = np.asarray(t, dtype=float)
    x = np.asarray(x, dtype=float)
    if t.ndim != 1 or x.shape[0] != t.size or t.size < 2:
        raise ValueError("wall_contact_time: need t (n,) and x (n, ...) with n >= 2")
    touching = ~inside_tank(x[:-1, :2], walls, walls.radius)
    return float(np.sum(np.diff(t)[touching]))


# --- parameter vector for the compiled kernels -------------------------------------------
def check_blade(blade: str) -> str:
    """``blade`` if it is one of :data:`BLADE_MODELS`, else ``ValueError`` naming them."""
    if not isinstance(blade, str) or blade not in BLADE_MODELS:
        raise ValueError(f"blade must be one of {BLADE_MODELS}, got {blade!r}")
    return blade


def _pack(robot: RobotParams, blade: str = "full") -> np.ndarray:
    """The kernels' parameter vector; the last entry is 1 when the blade element's normal velocity
    includes the body's motion (``blade="full"``), 0 when it does not (``"reduced"``)."""
    return np.array(
        [
            robot.m1, robot.m2, robot.J3, robot.c1, robot.c2, robot.c4,
            robot.fin_offset, robot.fin_span, robot.fin_force_coef,
            robot.fin_effective_mass, robot.fin_effective_mass * robot.fin_span**2 / 12.0,
            1.0 if check_blade(blade) == "full" else 0.0,
        ]
    )  # fmt: skip


# --- body terms, eq. (8) ----------------------------------------------------------------
_TINY = 1e-300  # keeps 0/0 at rest finite without a branch: v_x v_y^2 / (|V| + tiny) -> 0


def _body_terms_formula(vx, vy, wz, m1, m2, J3, c1, c2, c4):
    speed = np.sqrt(vx * vx + vy * vy)
    # |V| * alpha_eff with alpha_eff = v_x v_y / |V|^2 = sin(2 alpha)/2 (see angle_of_attack)
    speed_alpha = vx * vy / (speed + _TINY)
    f1 = (m2 / m1) * vy * wz - (c1 / m1) * vx * speed + (c2 / m1) * vy * speed_alpha
    f2 = -(m1 / m2) * vx * wz - (c1 / m2) * vy * speed - (c2 / m2) * vx * speed_alpha
    f3 = ((m1 - m2) / J3) * vx * vy - c4 * wz * np.abs(wz)
    return f1, f2, f3


_body_terms_kernel = numba.njit(cache=True)(_body_terms_formula)


def angle_of_attack(vx, vy):
    """Effective angle of attack in rad used in the body terms (8) (docs/design.md, decision 6).

    The paper's ``alpha = arctan(v_y / v_x)`` is singular at ``v_x = 0`` and jumps by pi there.
    We use ``alpha_eff = sin(2 alpha) / 2 = v_x v_y / (v_x^2 + v_y^2)``: equal to ``arctan`` to
    first order (``alpha - alpha_eff = 2 alpha^3 / 3 + ...``, 1 % at 7 deg), smooth everywhere
    but the origin, where ``|V| alpha_eff`` is continuous and zero; it vanishes in pure sway
    (a body symmetric about its xz-plane has no lift broadside) and has the same sign as the
    paper's ``arctan(v_y/v_x)`` in backward swimming, so the lift keeps opposing side-slip.
    Returns 0 at rest.
    """
    vx = np.asarray(vx, dtype=float)
    vy = np.asarray(vy, dtype=float)
    return vx * vy / (vx * vx + vy * vy + _TINY)


def body_terms(vx, vy, wz, robot: RobotParams):
    """Body terms ``f1, f2, f3`` of eq. (8), in m/s^2, m/s^2, rad/s^2.

    ``vx, vy`` in m/s, ``wz`` in rad/s (scalars or arrays). The lift uses the effective angle
    of attack of :func:`angle_of_attack`; finite everywhere, zero at rest.
    """
    if type(vx) is float and type(vy) is float and type(wz) is float:  # scalars: the same formula
        if not (math.isfinite(vx) and math.isfinite(vy) and math.isfinite(wz)):
            raise ValueError("body_terms: velocities must be finite")
        return _body_terms_formula(vx, vy, wz, robot.m1, robot.m2, robot.J3, robot.c1, robot.c2, robot.c4)
    arrays = [np.asarray(a, dtype=float) for a in (vx, vy, wz)]
    if not all(np.all(np.isfinite(a)) for a in arrays):
        raise ValueError("body_terms: velocities must be finite")
    return _body_terms_formula(*arrays, robot.m1, robot.m2, robot.J3, robot.c1, robot.c2, robot.c4)


# --- fin loads (hydrodynamic + inertial), decision 4 -------------------------------------
@numba.njit(cache=True, nogil=True)
def _poly_integrals(a, b, lo, hi):
    """int_lo^hi (a + b r)^2 dr and int_lo^hi r (a + b r)^2 dr."""
    d1 = hi - lo
    d2 = hi * hi - lo * lo
    d3 = hi**3 - lo**3
    d4 = hi**4 - lo**4
    return (
        a * a * d1 + a * b * d2 + b * b * d3 / 3.0,
        a * a * d2 / 2.0 + 2.0 * a * b * d3 / 3.0 + b * b * d4 / 4.0,
    )


@numba.njit(cache=True, nogil=True)
def _span_integrals(a, b, span):
    """``I0 = int_0^S w|w| dr`` and ``I1 = int_0^S r w|w| dr`` for ``w = a + b r`` (exact)."""
    root_inside = b != 0.0 and 0.0 < -a / b < span
    if not root_inside:
        s = 1.0 if a + 0.5 * b * span >= 0.0 else -1.0
        i0, i1 = _poly_integrals(a, b, 0.0, span)
        return s * i0, s * i1
    r0 = -a / b
    s_lo = 1.0 if a >= 0.0 else -1.0  # sign of w on [0, r0)
    i0a, i1a = _poly_integrals(a, b, 0.0, r0)
    i0b, i1b = _poly_integrals(a, b, r0, span)
    return s_lo * (i0a - i0b), s_lo * (i1a - i1b)


@numba.njit(cache=True, nogil=True)
def _fin_load(vx, vy, wz, g, gdot, gddot, sigma, P):
    """Force (N, body frame) and moment (N m) of one fin on the body."""
    Cp, Sp, kf, mp, Ic, body = P[6], P[7], P[8], P[9], P[10], P[11]
    sg, cg = math.sin(g), math.cos(g)
    # hydrodynamic: w = a + b r along the normal n = (sin g, -sigma cos g); blade "full" (body = 1)
    # includes the body's motion V_b + omega x p(r), "reduced" (body = 0) only -r gdot
    if body != 0.0:
        a = vx * sg - sigma * (vy * cg + wz * Cp * sg)
        b = -sigma * wz - gdot
    else:
        a = 0.0
        b = -gdot
    i0, i1 = _span_integrals(a, b, Sp)
    fx = -kf * i0 * sg
    fy = kf * i0 * sigma * cg
    mz = sigma * kf * (i1 + Cp * sg * i0)
    # inertial reaction of the fin's centre of mass c = (0, sigma Cp) + (Sp/2)(cos g, sigma sin g)
    h = 0.5 * Sp
    acx = h * (-gddot * sg - gdot * gdot * cg)
    acy = sigma * h * (gddot * cg - gdot * gdot * sg)
    fix = -mp * acx
    fiy = -mp * acy
    cx = h * cg
    cy = sigma * (Cp + h * sg)
    mz += cx * fiy - cy * fix - Ic * sigma * gddot
    return fx + fix, fy + fiy, mz


def fin_load(velocity, g, gdot, gddot, robot: RobotParams, side: str = "right", blade: str = "full"):
    """One fin's load on the body in the plant (docs/design.md, decision 4).

    Parameters
    ----------
    velocity : (v_cx, v_cy, omega_z)
        Body velocity in m/s, m/s, rad/s.
    g, gdot, gddot : float
        Fin angle (rad), rate (rad/s), acceleration (rad/s^2).
    robot : RobotParams
    side : {"right", "left"}
    blade : {"full", "reduced"}
        Whether the element's normal velocity includes the body's motion (:data:`BLADE_MODELS`).

    Returns
    -------
    (Fx, Fy, Mz) : tuple of float
        Force in N (body frame) and moment about the centre of mass in N m: the blade-element
        hydrodynamic load plus the fin's inertial reaction.
    """
    vals = [float(v) for v in (*velocity, g, gdot, gddot)]
    if not all(math.isfinite(v) for v in vals):
        raise ValueError("fin_load: inputs must be finite")
    return _fin_load(*vals, side_sign(side), _pack(robot, blade))


# --- plant right-hand side and RK4 integration --------------------------------------------
@numba.njit(cache=True, nogil=True)
def _wall_load(X, Y, psi, vx, vy, wz, W):
    """Force (N, body frame) and moment (N m) of the tank walls on the body (module docstring).

    ``W`` is :meth:`WallParams.vector` (``W[9] == 0``: no walls)."""
    if W[9] == 0.0:
        return 0.0, 0.0, 0.0
    R, k, c, mu, vf = W[4], W[5], W[6], W[7], W[8]
    cp, sp = math.cos(psi), math.sin(psi)
    VX = vx * cp - vy * sp
    VY = vx * sp + vy * cp
    FX = 0.0
    FY = 0.0
    M = 0.0
    for wall in range(4):
        if wall == 0:
            nx, ny, d = 1.0, 0.0, X - W[0]
        elif wall == 1:
            nx, ny, d = -1.0, 0.0, W[1] - X
        elif wall == 2:
            nx, ny, d = 0.0, 1.0, Y - W[2]
        else:
            nx, ny, d = 0.0, -1.0, W[3] - Y
        if d >= R:
            continue
        fn = k * (R - d) - c * (VX * nx + VY * ny)
        if fn <= 0.0:
            continue
        tx, ty = -ny, nx
        vt = VX * tx + VY * ty - wz * R  # contact point -R n: omega x (-R n) . t = -omega R
        ft = -mu * fn * math.tanh(vt / vf)
        FX += fn * nx + ft * tx
        FY += fn * ny + ft * ty
        M -= R * ft
    return FX * cp + FY * sp, -FX * sp + FY * cp, M


@numba.njit(cache=True, nogil=True)
def _servo(g_c, gd_c, gdd_c, g_s, S):
    """Fin angle, rate, acceleration the fin load sees: eq. (9) (``S[2] == 0``) or the servo at
    ``g_s`` tracking it with rate limit ``S[0]`` rad/s and gain ``S[1]`` 1/s."""
    if S[2] == 0.0:
        return g_c, gd_c, gdd_c
    e = g_c - g_s
    u = gd_c + S[1] * e
    if u > S[0]:
        return g_s, S[0], 0.0
    if u < -S[0]:
        return g_s, -S[0], 0.0
    return g_s, u, gdd_c + S[1] * (gd_c - u)


@numba.njit(cache=True, nogil=True)
def _plant_deriv(x, tau, bR, bL, powR, powL, P, W, S, out):
    """Derivative of the extended state ``(X, Y, psi, v_cx, v_cy, omega_z, g_sR, g_sL)``."""
    gcR, gdcR, gddcR = _kinematics(tau, bR[0], bR[1], bR[2], bR[3], powR)
    gcL, gdcL, gddcL = _kinematics(tau, bL[0], bL[1], bL[2], bL[3], powL)
    gR, gdR, gddR = _servo(gcR, gdcR, gddcR, x[6], S)
    gL, gdL, gddL = _servo(gcL, gdcL, gddcL, x[7], S)
    vx, vy, wz = x[3], x[4], x[5]
    fxR, fyR, mR = _fin_load(vx, vy, wz, gR, gdR, gddR, -1.0, P)
    fxL, fyL, mL = _fin_load(vx, vy, wz, gL, gdL, gddL, 1.0, P)
    fxW, fyW, mW = _wall_load(x[0], x[1], x[2], vx, vy, wz, W)
    f1, f2, f3 = _body_terms_kernel(vx, vy, wz, P[0], P[1], P[2], P[3], P[4], P[5])
    c, s = math.cos(x[2]), math.sin(x[2])
    out[0] = vx * c - vy * s
    out[1] = vx * s + vy * c
    out[2] = wz
    out[3] = f1 + (fxR + fxL + fxW) / P[0]
    out[4] = f2 + (fyR + fyL + fyW) / P[1]
    out[5] = f3 + (mR + mL + mW) / P[2]
    out[6] = gdR
    out[7] = gdL


_NX = 8  # extended state: the 6 of eq. (7) and the two servo angles


@numba.njit(cache=True, nogil=True)
def _plant_beat(x0, bR, bL, P, W, S, dt_max, times, states):
    """RK4 over one fin beat; steps aligned with both fins' stroke switches.

    ``x0`` is the extended state (8,). Writes the state after every step into ``states``
    (row 0 = x0) and the beat-relative times into ``times``; returns the number of rows written.
    """
    period = bR[2]
    t1R = period / (bR[3] + 1.0)
    t1L = period / (bL[3] + 1.0)
    cuts = np.array([0.0, min(t1R, t1L), max(t1R, t1L), period])
    x = x0.copy()
    k1 = np.empty(_NX)
    k2 = np.empty(_NX)
    k3 = np.empty(_NX)
    k4 = np.empty(_NX)
    tmp = np.empty(_NX)
    row = 0
    times[0] = 0.0
    states[0, :] = x
    for seg in range(3):
        a, b = cuts[seg], cuts[seg + 1]
        if b - a <= 1e-12:
            continue
        mid = 0.5 * (a + b)
        powR = mid < t1R
        powL = mid < t1L
        n = math.ceil((b - a) / dt_max - 1e-9)
        h = (b - a) / n
        for i in range(n):
            t = a + i * h
            _plant_deriv(x, t, bR, bL, powR, powL, P, W, S, k1)
            for j in range(_NX):
                tmp[j] = x[j] + 0.5 * h * k1[j]
            _plant_deriv(tmp, t + 0.5 * h, bR, bL, powR, powL, P, W, S, k2)
            for j in range(_NX):
                tmp[j] = x[j] + 0.5 * h * k2[j]
            _plant_deriv(tmp, t + 0.5 * h, bR, bL, powR, powL, P, W, S, k3)
            for j in range(_NX):
                tmp[j] = x[j] + h * k3[j]
            _plant_deriv(tmp, t + h, bR, bL, powR, powL, P, W, S, k4)
            for j in range(_NX):
                x[j] += h * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j]) / 6.0
            row += 1
            times[row] = a + (i + 1) * h
            states[row, :] = x
    return row + 1


def _beat_vector(beat: FinBeat) -> np.ndarray:
    return np.array([beat.gamma0, beat.gammaA, beat.period, beat.zeta])


def _wall_vector(walls) -> np.ndarray:
    if walls is None:
        return _NO_WALLS
    if not isinstance(walls, WallParams):
        raise TypeError(f"walls must be a WallParams or None, got {type(walls).__name__}")
    return walls.vector()


def _servo_vector(servo) -> np.ndarray:
    if servo is None:
        return _NO_SERVO
    if not isinstance(servo, ServoParams):
        raise TypeError(f"servo must be a ServoParams or None, got {type(servo).__name__}")
    return servo.vector()


def plant_rhs(t, state, pair: BeatPair, robot: RobotParams, walls: WallParams | None = None,
              blade: str = "full") -> np.ndarray:  # fmt: skip
    """Right-hand side of the plant, eq. (7) with the blade-element fin loads (fins on eq. 9).

    ``t`` in s into the beat (wrapped by the period), ``state`` as in the module docstring,
    ``walls`` the optional tank walls, ``blade`` one of :data:`BLADE_MODELS`. Returns ``dx/dt`` (6,).
    """
    state = _check_state(state)
    tau = float(t) % pair.period
    out = np.empty(_NX)
    _plant_deriv(
        np.concatenate([state, [0.0, 0.0]]), tau, _beat_vector(pair.right), _beat_vector(pair.left),
        tau <= pair.right.power_time, tau <= pair.left.power_time, _pack(robot, blade), _wall_vector(walls),
        _NO_SERVO, out,
    )  # fmt: skip
    return out[:6]


@dataclass(frozen=True)
class Trajectory:
    """A simulated trajectory: times ``t`` (s, shape (n,)) and states ``x`` (shape (n, 6)).

    ``fins`` (n, 2): the servo angles ``(g_sR, g_sL)`` in rad when the plant ran with the servo
    model, else None (the fins then follow eq. 9 exactly).
    """

    t: np.ndarray
    x: np.ndarray
    fins: np.ndarray | None = None

    def at(self, times) -> np.ndarray:
        """States linearly interpolated at ``times`` (s); heading is not wrapped."""
        times = np.asarray(times, dtype=float)
        return np.stack([np.interp(times, self.t, self.x[:, j]) for j in range(6)], axis=-1)

    @property
    def final(self) -> np.ndarray:
        """The last state."""
        return self.x[-1].copy()


def _check_finite(values, size: int, what: str) -> np.ndarray:
    arr = np.asarray(values, dtype=float)
    if arr.shape != (size,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{what} must be {size} finite numbers, got {values!r}")
    return arr


def _check_state(state0) -> np.ndarray:
    return _check_finite(state0, 6, "state (X, Y, psi, v_cx, v_cy, omega_z)")


def simulate_plant(robot: RobotParams, beats, state0, t0: float = 0.0, dt_max: float = DT_MAX, *,
                   walls: WallParams | None = None, servo: ServoParams | None = None,
                   fins0=None, blade: str = "full") -> Trajectory:  # fmt: skip
    """Simulate the plant (eq. 7, blade-element fins) for a sequence of fin beats.

    Parameters
    ----------
    robot : RobotParams
    beats : sequence of BeatPair
        One entry per fin-beat period, applied back to back.
    state0 : array_like, shape (6,)
    t0 : float
        Start time in s.
    dt_max : float
        Largest RK4 step in s (steps also land on every stroke switch).
    walls : WallParams, optional
        The tank's walls (default None: the paper's infinite domain).
    servo : ServoParams, optional
        The servo model (default None: the fins follow eq. 9 exactly).
    fins0 : (g_sR, g_sL), optional
        Servo angles in rad at ``t0`` (default: where the first beat of eq. 9 starts).
    blade : {"full", "reduced"}
        The blade element's normal velocity with or without the body's motion
        (:data:`BLADE_MODELS`; default ``"full"``, docs/design.md, decision 4).

    Returns
    -------
    Trajectory
        Every integration step, times absolute; ``fins`` when ``servo`` is given.
    """
    x6 = _check_state(state0)
    if not math.isfinite(t0):
        raise ValueError(f"simulate_plant: t0 = {t0!r} must be finite")
    if not dt_max > 0:
        raise ValueError("dt_max must be > 0 s")
    P = _pack(robot, blade)
    W = _wall_vector(walls)
    S = _servo_vector(servo)
    beats = list(beats)
    if fins0 is None:
        first = beats[0] if beats and isinstance(beats[0], BeatPair) else BeatPair.still(robot)
        fins0 = (first.right.gamma0 - first.right.gammaA, first.left.gamma0 - first.left.gammaA)
    x = np.concatenate([x6, _check_finite(fins0, 2, "simulate_plant: fins0")])
    t_chunks = [np.array([t0])]
    x_chunks = [x[None, :]]
    t = t0
    for k, pair in enumerate(beats):
        if not isinstance(pair, BeatPair):
            raise TypeError(f"beats[{k}] must be a BeatPair, got {type(pair).__name__}")
        cap = math.ceil(pair.period / dt_max) + 4
        times = np.empty(cap)
        states = np.empty((cap, _NX))
        n = _plant_beat(x, _beat_vector(pair.right), _beat_vector(pair.left), P, W, S, dt_max, times, states)
        t_chunks.append(t + times[1:n])
        x_chunks.append(states[1:n])
        x = states[n - 1]
        t += pair.period
    xx = np.concatenate(x_chunks)
    fins = xx[:, 6:].copy() if servo is not None else None
    return Trajectory(np.concatenate(t_chunks), xx[:, :6].copy(), fins)


def plant_cycle_average(robot: RobotParams, pair: BeatPair, velocity, nodes: int = 64,
                        blade: str = "full") -> np.ndarray:  # fmt: skip
    """The plant's fin loads averaged over one beat at a fixed body velocity.

    Parameters
    ----------
    velocity : (v_cx, v_cy, omega_z)
        Held constant over the beat (m/s, m/s, rad/s).
    nodes : int
        Gauss-Legendre nodes per stroke segment.
    blade : {"full", "reduced"}
        See :data:`BLADE_MODELS`.

    Returns
    -------
    ndarray, shape (2, 3)
        Rows right, left; columns ``F_x/m1`` (m/s^2), ``F_y/m2`` (m/s^2), ``M_z/J3`` (rad/s^2),
        comparable with :func:`fishlab.fins.averaged_fin_forces`.
    """
    vx, vy, wz = _check_finite(velocity, 3, "plant_cycle_average: velocity")
    if nodes < 2:
        raise ValueError(f"plant_cycle_average: nodes = {nodes} must be >= 2")
    P = _pack(robot, blade)
    xg, wg = np.polynomial.legendre.leggauss(nodes)
    out = np.zeros((2, 3))
    for row, (beat, sigma) in enumerate(((pair.right, -1.0), (pair.left, 1.0))):
        for power, (a, b) in ((True, (0.0, beat.power_time)), (False, (beat.power_time, beat.period))):
            for xi, wi in zip(xg, wg, strict=True):
                tau = 0.5 * (b - a) * xi + 0.5 * (a + b)
                g, gd, gdd = _kinematics(tau, beat.gamma0, beat.gammaA, beat.period, beat.zeta, power)
                load = _fin_load(vx, vy, wz, g, gd, gdd, sigma, P)
                out[row] += 0.5 * (b - a) * wi * np.array(load)
        out[row] /= beat.period
    return out / np.array([robot.m1, robot.m2, robot.J3])


# --- averaged model, eq. (10) ------------------------------------------------------------
class Scaling(Protocol):
    """Scaling functions ``K_fx, K_fy, K_m`` of eq. (10) for one fin's beat."""

    def factors(self, beat: FinBeat, side: str) -> tuple[float, float, float]:
        """``(K_fx, K_fy, K_m)`` for ``beat`` on ``side`` ("right" or "left")."""
        ...


class UnitScaling:
    """``K_fx = K_fy = K_m = 1``: the unscaled averaged model."""

    def factors(self, beat: FinBeat, side: str) -> tuple[float, float, float]:
        """Always ``(1, 1, 1)``."""
        return (1.0, 1.0, 1.0)

    def __repr__(self) -> str:
        return "UnitScaling()"


def fin_inputs(pair: BeatPair, robot: RobotParams, scaling: Scaling | None = None) -> np.ndarray:
    """Effective fin inputs ``u = (u1, u2, u3)`` of eq. (19)-(21), in m/s^2, m/s^2, rad/s^2.

    ``scaling=None`` means K = 1.
    """
    scaling = UnitScaling() if scaling is None else scaling
    u = np.zeros(3)
    for beat, side in ((pair.right, "right"), (pair.left, "left")):
        u += np.array(scaling.factors(beat, side)) * np.array(averaged_fin_forces(beat, robot, side))
    return u


def averaged_rhs(state, u, robot: RobotParams) -> np.ndarray:
    """Right-hand side of the averaged model, eq. (10) in the control-affine form (22).

    ``u = (u1, u2, u3)`` are the effective fin inputs (see :func:`fin_inputs`).
    """
    x = _check_state(state)
    u = _check_finite(u, 3, "averaged_rhs: u = (u1, u2, u3)")
    f1, f2, f3 = body_terms(x[3], x[4], x[5], robot)
    c, s = math.cos(x[2]), math.sin(x[2])
    return np.array([x[3] * c - x[4] * s, x[3] * s + x[4] * c, x[5], f1 + u[0], f2 + u[1], f3 + u[2]])


@numba.njit(cache=True, nogil=True)
def _averaged_span(x0, u, duration, n, P, W, times, states):
    """RK4 of the averaged model with constant inputs ``u`` over ``duration`` in ``n`` steps
    (tank walls ``W`` as in the plant)."""
    h = duration / n
    x = x0.copy()
    k = np.empty((4, 6))
    tmp = np.empty(6)
    times[0] = 0.0
    states[0, :] = x
    for i in range(n):
        for stage in range(4):
            if stage == 0:
                tmp[:] = x
            elif stage == 3:
                tmp[:] = x + h * k[2]
            else:
                tmp[:] = x + 0.5 * h * k[stage - 1]
            f1, f2, f3 = _body_terms_kernel(tmp[3], tmp[4], tmp[5], P[0], P[1], P[2], P[3], P[4], P[5])
            fxW, fyW, mW = _wall_load(tmp[0], tmp[1], tmp[2], tmp[3], tmp[4], tmp[5], W)
            c, s = math.cos(tmp[2]), math.sin(tmp[2])
            k[stage, 0] = tmp[3] * c - tmp[4] * s
            k[stage, 1] = tmp[3] * s + tmp[4] * c
            k[stage, 2] = tmp[5]
            k[stage, 3] = f1 + u[0] + fxW / P[0]
            k[stage, 4] = f2 + u[1] + fyW / P[1]
            k[stage, 5] = f3 + u[2] + mW / P[2]
        x += h * (k[0] + 2.0 * k[1] + 2.0 * k[2] + k[3]) / 6.0
        times[i + 1] = (i + 1) * h
        states[i + 1, :] = x


def simulate_averaged(
    robot: RobotParams, beats, state0, scaling: Scaling | None = None, t0: float = 0.0, dt: float = 0.01,
    *, walls: WallParams | None = None,
) -> Trajectory:
    """Simulate the averaged model (10) with the inputs of each beat held over its period.

    ``beats`` is a sequence of :class:`BeatPair`; ``scaling=None`` means K = 1; ``dt`` is the RK4
    step in s; ``walls`` the optional tank walls (the plant's contact model). Returns every step.
    """
    x = _check_state(state0)
    if not dt > 0:
        raise ValueError(f"simulate_averaged: dt = {dt!r} s must be > 0")
    P = _pack(robot)
    W = _wall_vector(walls)
    t_chunks = [np.array([t0])]
    x_chunks = [x[None, :]]
    t = t0
    for pair in beats:
        u = fin_inputs(pair, robot, scaling)
        n = max(1, math.ceil(pair.period / dt - 1e-9))
        times = np.empty(n + 1)
        states = np.empty((n + 1, 6))
        _averaged_span(x, u, pair.period, n, P, W, times, states)
        t_chunks.append(t + times[1:])
        x_chunks.append(states[1:])
        x = states[-1]
        t += pair.period
    return Trajectory(np.concatenate(t_chunks), np.concatenate(x_chunks))
