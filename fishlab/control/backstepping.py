"""Backstepping outer loop with the auxiliary system for input mismatch (section III-B, eq. 14-38).

The controller computes nominal inputs ``v = (v1, v2, v3)`` (eq. 36) from the tracking error
(eq. 14-15), the measured body velocities and the auxiliary states ``lambda_1..lambda_6``
(eq. 23); the inner loop (:func:`fishlab.control.allocation.allocate`, eq. 39) turns ``v`` into
feasible fin-beat parameters whose realised inputs ``u`` generally differ from ``v``; the
difference ``u - v`` drives the auxiliary system.

Erratum (docs/design.md): the printed (37a) and (37b) are incomplete. Here Gamma is the one for which
``dV2/dt`` equals (35) exactly (derived in SymPy in :mod:`fishlab.symbolic.backstepping` and
notebook 04)::

    Gamma_1 = (37a) - zeta_1 dlambda_1 - zeta_2 lambda_2 - K_Xe dXbar_e - K_1 Zbar_1
    Gamma_2 = (37b) - zeta_3 dlambda_3 - zeta_4 lambda_4 - K_Ye dYbar_e - K_2 Zbar_2
    Gamma_3 = (37c)

with ``dlambda_1 = -zeta_1 lambda_1 + lambda_2`` etc. from (23) and the error rates from (18).
The realised inputs ``u`` cancel out of ``dV2/dt`` identically (that is what the ``u - v``
terms of (23) are for), so (35) holds whatever the inner loop achieves.

Units: errors in m, m, rad; velocities in m/s, m/s, rad/s; inputs ``u, v`` are accelerations
(m/s^2, m/s^2, rad/s^2) as in (19)-(22); gains in 1/s.
"""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np
from scipy.linalg import expm

from fishlab.angles import wrap_angle
from fishlab.config import Bound, check_bounds, schema_keys
from fishlab.control.common import FinCommand
from fishlab.model import averaged_rhs, body_terms
from fishlab.params import ParameterError, RobotParams, data_path, load_toml_table
from fishlab.reference import ReferenceSample

__all__ = [
    "Backstepping",
    "BacksteppingGains",
    "BacksteppingRecord",
    "ClosedLoopResult",
    "GainCondition",
    "auxiliary_rhs",
    "box_saturation",
    "mask_intervals",
    "propagate_auxiliary",
    "simulate_closed_loop",
    "tracking_error",
    "unrealised",
    "v2_increase",
]

_GAIN_SCHEMA: dict[str, dict[str, str]] = {
    "outer": {k: k for k in ("K_Xe", "K_Ye", "K_psie", "K1", "K2", "K3")},
    "auxiliary": {f"zeta_{i}": f"zeta{i}" for i in range(1, 7)},
}
_GAIN_SOURCE = {name: (sec, key) for sec, keys in _GAIN_SCHEMA.items() for key, name in keys.items()}
# Plausibility bound of every gain, 1/s (checked by from_toml after __post_init__).
_GAIN_BOUNDS = {name: Bound(0, 1000, "1/s", lo_open=True) for name in _GAIN_SOURCE}


# --- gains ----------------------------------------------------------------------------------
@dataclass(frozen=True)
class GainCondition:
    """One stability condition below eq. (38): ``value > bound``."""

    name: str
    value: float
    bound: float

    @property
    def satisfied(self) -> bool:
        """True when ``value > bound`` strictly."""
        return self.value > self.bound

    @property
    def margin(self) -> float:
        """``value - bound``."""
        return self.value - self.bound


@dataclass(frozen=True)
class BacksteppingGains:
    """Backstepping and auxiliary-system gains (section IV-B), all in 1/s and > 0.

    ``K_Xe, K_Ye, K_psie``: modified tracking-error gains (29)-(31); ``K1, K2, K3``: virtual-input
    error gains (35); ``zeta1..zeta6``: auxiliary-system decay rates (23).
    """

    K_Xe: float
    K_Ye: float
    K_psie: float
    K1: float
    K2: float
    K3: float
    zeta1: float
    zeta2: float
    zeta3: float
    zeta4: float
    zeta5: float
    zeta6: float
    source: str = field(default="<constructor>", compare=False)

    def __post_init__(self):
        for f in fields(self):
            if f.name == "source":
                continue
            value = getattr(self, f.name)
            if self.source != "<constructor>":
                sec, key = _GAIN_SOURCE[f.name]
                where = f"{self.source}: [{sec}] {key}"
            else:
                where = f"BacksteppingGains.{f.name}"
            if not isinstance(value, int | float) or isinstance(value, bool) or not math.isfinite(value):
                raise ParameterError(f"{where} = {value!r} must be a finite number")
            if value <= 0:
                raise ParameterError(f"{where} = {value!r} must be > 0 (gains are positive, eq. 23-38)")

    @classmethod
    def from_toml(cls, path) -> BacksteppingGains:
        """Load gains from a TOML file with sections ``[outer]`` and ``[auxiliary]``."""
        values = load_toml_table(Path(path), _GAIN_SCHEMA)
        gains = cls(**values, source=str(path))
        check_bounds(path, values, _GAIN_BOUNDS, schema_keys(_GAIN_SCHEMA))
        return gains

    @classmethod
    def paper(cls) -> BacksteppingGains:
        """The paper's gains (section IV-B) from ``data/backstepping.toml``."""
        return cls.from_toml(data_path("backstepping.toml"))

    def gain_conditions(self) -> list[GainCondition]:
        """The sufficient conditions below eq. (38) for ``dV2/dt < 0`` away from the origin.

        ``K_Xe, K_Ye, K_psie > 0`` and ``K1 > 1/(4 K_Xe)``, ``K2 > 1/(4 K_Ye)``,
        ``K3 > 1/(4 K_psie)``.
        """
        return [
            GainCondition("K_Xe > 0", self.K_Xe, 0.0),
            GainCondition("K_Ye > 0", self.K_Ye, 0.0),
            GainCondition("K_psie > 0", self.K_psie, 0.0),
            GainCondition("K1 > 1/(4 K_Xe)", self.K1, 1.0 / (4.0 * self.K_Xe)),
            GainCondition("K2 > 1/(4 K_Ye)", self.K2, 1.0 / (4.0 * self.K_Ye)),
            GainCondition("K3 > 1/(4 K_psie)", self.K3, 1.0 / (4.0 * self.K_psie)),
        ]

    def satisfies_conditions(self) -> bool:
        """True when every condition of :meth:`gain_conditions` holds."""
        return all(c.satisfied for c in self.gain_conditions())

    @property
    def zetas(self) -> np.ndarray:
        """``(zeta1, ..., zeta6)`` in 1/s."""
        return np.array([self.zeta1, self.zeta2, self.zeta3, self.zeta4, self.zeta5, self.zeta6])


# --- error model, eq. (14)-(15), and auxiliary system, eq. (23) ------------------------------
def _finite_vector(x, n: int, name: str) -> np.ndarray:
    a = np.asarray(x, dtype=float).reshape(-1)
    if a.shape != (n,):
        raise ValueError(f"{name} must have {n} entries, got shape {np.shape(x)}")
    if not all(map(math.isfinite, a.tolist())):
        raise ValueError(f"{name} must be finite, got {a}")
    return a


def tracking_error(state, X_r: float, Y_r: float, psi_r: float) -> np.ndarray:
    """Body-frame tracking error ``(X_e, Y_e, psi_e)``, eq. (14)-(15), in m, m, rad.

    ``state = (X, Y, psi, ...)`` (m, m, rad; extra entries ignored); ``psi_e`` is wrapped to
    ``(-pi, pi]``.
    """
    s = np.asarray(state, dtype=float).reshape(-1)
    if s.size < 3 or not np.all(np.isfinite(s[:3])) or not all(map(math.isfinite, (X_r, Y_r, psi_r))):
        raise ValueError("tracking_error: state and reference pose must be finite")
    dX, dY = s[0] - X_r, s[1] - Y_r
    c, sn = math.cos(s[2]), math.sin(s[2])
    return np.array([c * dX + sn * dY, -sn * dX + c * dY, wrap_angle(s[2] - psi_r)])


def auxiliary_rhs(aux, du, X_e: float, Y_e: float, zetas) -> np.ndarray:
    """Right-hand side of the auxiliary system (23).

    ``aux = (lambda_1..lambda_6)``, ``du = u - v`` (m/s^2, m/s^2, rad/s^2), ``X_e, Y_e`` in m,
    ``zetas = (zeta_1..zeta_6)`` in 1/s.
    """
    lam = np.asarray(aux, dtype=float)
    z = np.asarray(zetas, dtype=float)
    d1, d2, d3 = du
    return np.array(
        [
            -z[0] * lam[0] + lam[1],
            -z[1] * lam[1] + d1 + Y_e * d3,
            -z[2] * lam[2] + lam[3],
            -z[3] * lam[3] + d2 - X_e * d3,
            -z[4] * lam[4] + lam[5],
            -z[5] * lam[5] + d3,
        ]
    )


def propagate_auxiliary(aux, du, X_e: float, Y_e: float, zetas, duration: float) -> np.ndarray:
    """Exact solution of the auxiliary system (23) over ``duration`` s with ``du``, ``X_e``, ``Y_e``
    held constant (zero-order hold over one control sample).

    (23) is then linear with constant forcing ``b``: ``lambda(t) = e^{At} lambda(0) +
    (int_0^t e^{As} ds) b``, both matrices from one ``expm`` of a 12x12 block matrix, cached per
    (gains, duration) (no special case when ``zeta_1 = zeta_2`` or ``zeta_5 = zeta_6``).
    """
    if not (math.isfinite(duration) and duration >= 0):
        raise ValueError(f"propagate_auxiliary: duration must be >= 0 s, got {duration!r}")
    lam = _finite_vector(aux, 6, "aux")
    d = _finite_vector(du, 3, "du")
    forcing = np.array([0.0, d[0] + Y_e * d[2], 0.0, d[1] - X_e * d[2], 0.0, d[2]])
    transition, integral = _auxiliary_transition(tuple(float(x) for x in zetas), float(duration))
    return transition @ lam + integral @ forcing


@functools.lru_cache(maxsize=64)
def _auxiliary_transition(zetas: tuple, duration: float) -> tuple[np.ndarray, np.ndarray]:
    """``exp(A t)`` and ``int_0^t exp(A s) ds`` of the homogeneous part of (23); they depend only
    on the gains and the sample time, so each control step costs two 6x6 products."""
    A = np.zeros((6, 6))
    for i in range(6):
        A[i, i] = -zetas[i]
    A[0, 1] = A[2, 3] = A[4, 5] = 1.0
    block = np.zeros((12, 12))
    block[:6, :6] = A
    block[:6, 6:] = np.eye(6)
    full = expm(block * duration)  # [[e^{At}, int_0^t e^{As} ds], [0, I]]
    transition, integral = full[:6, :6].copy(), full[:6, 6:].copy()
    transition.setflags(write=False)
    integral.setflags(write=False)
    return transition, integral


# --- diagnostics ----------------------------------------------------------------------------
@dataclass(frozen=True)
class BacksteppingRecord:
    """One control step's diagnostics.

    ``t`` s; ``error = (X_e, Y_e, psi_e)``; ``v`` nominal and ``u`` realised inputs
    (m/s^2, m/s^2, rad/s^2); ``aux`` the auxiliary states used at ``t`` and ``aux_next`` those at
    ``t + t_s``; ``modified = (Xbar_e, Ybar_e, psibar_e)`` (24); ``Z = (Zbar_1, Zbar_2, Zbar_3)``
    (26)-(28); ``V2`` the Lyapunov function (33); ``cost`` the allocation cost (39);
    ``allocation_time`` and ``solve_time`` in s (allocation alone, whole step).
    """

    t: float
    error: np.ndarray
    v: np.ndarray
    u: np.ndarray
    aux: np.ndarray
    aux_next: np.ndarray
    modified: np.ndarray
    Z: np.ndarray
    V2: float
    cost: float
    allocation_time: float
    solve_time: float


# --- the controller -------------------------------------------------------------------------
class Backstepping:
    """Dual-loop controller: backstepping outer loop (eq. 36) with the auxiliary system (23), and
    the fin-parameter allocation (39) as inner loop.

    Parameters
    ----------
    robot : RobotParams
    gains : BacksteppingGains, optional
        ``None`` means :meth:`BacksteppingGains.paper`.
    scaling : Scaling, optional
        Passed to the allocator (``None``: K = 1).
    solver : str
        Passed to the allocator (``"fast"`` or ``"ga"``).
    sample_time : float
        ``t_s`` in s (the paper's 1 s): the auxiliary system is integrated over ``[t, t + t_s]``.
    allocator : callable, optional
        ``allocator(v, robot, scaling=..., solver=..., **allocation_options) -> Allocation``
        (attributes ``gamma_AR, gamma_AL, zeta_f, cost, u, solve_time``, optionally ``gamma0R,
        gamma0L``); ``None`` means :func:`fishlab.control.allocation.allocate`.
    allocation_options : dict, optional
        More keyword arguments of the allocator, e.g. ``{"bias": "free"}`` (BEYOND THE PAPER:
        the fin biases become decision variables, ``scaling`` must then be None) or
        ``{"tie_break": False}``. ``None`` (default): none, the paper's problem (39).
    """

    def __init__(
        self,
        robot: RobotParams,
        gains: BacksteppingGains | None = None,
        scaling=None,
        solver: str = "fast",
        sample_time: float = 1.0,
        allocator: Callable | None = None,
        allocation_options: dict | None = None,
    ):
        if not isinstance(robot, RobotParams):
            raise ValueError("Backstepping: robot must be a RobotParams")
        if not (isinstance(sample_time, int | float) and math.isfinite(sample_time) and sample_time > 0):
            raise ValueError(f"Backstepping: sample_time must be > 0 s, got {sample_time!r}")
        self.robot = robot
        self.gains = BacksteppingGains.paper() if gains is None else gains
        if not isinstance(self.gains, BacksteppingGains):
            raise ValueError("Backstepping: gains must be a BacksteppingGains")
        self.scaling = scaling
        self.solver = solver
        self.sample_time = float(sample_time)
        self._allocator = allocator
        if allocation_options is not None and not isinstance(allocation_options, dict):
            raise ValueError("Backstepping: allocation_options must be a dict of allocator keyword arguments")
        self.allocation_options = dict(allocation_options or {})
        self.reset()

    # -- state ---------------------------------------------------------------------------
    def reset(self) -> None:
        """Auxiliary states to zero; clear ``solve_times`` and ``history``."""
        self.aux = np.zeros(6)
        self.solve_times: list[float] = []
        self.history: list[BacksteppingRecord] = []

    @property
    def allocator(self) -> Callable:
        """The inner-loop allocator in use."""
        if self._allocator is None:
            from fishlab.control.allocation import allocate

            self._allocator = allocate
        return self._allocator

    # -- eq. (14)-(15) ---------------------------------------------------------------------
    def error(self, measured_state, reference_sample: ReferenceSample) -> np.ndarray:
        """``(X_e, Y_e, psi_e)`` of eq. (14)-(15) in m, m, rad; ``psi_e`` wrapped to (-pi, pi]."""
        r = reference_sample
        return tracking_error(measured_state, r.X_r, r.Y_r, r.psi_r)

    # -- eq. (24)-(31) ---------------------------------------------------------------------
    @staticmethod
    def _checked(error, velocity, aux, reference):
        return (
            _finite_vector(error, 3, "error"), _finite_vector(velocity, 3, "velocity"),
            _finite_vector(aux, 6, "aux"), _finite_vector(reference, 6, "reference"),
        )  # fmt: skip

    def _terms(self, error, velocity, aux, reference, checked=False):
        if not checked:
            error, velocity, aux, reference = self._checked(error, velocity, aux, reference)
        Xe, Ye, pe = error.tolist()
        vx, vy, wz = velocity.tolist()
        l1, l2, l3, l4, l5, l6 = aux.tolist()
        Vr, dVr, pbr, dpbr, wr, dwr = reference.tolist()
        g = self.gains
        c, s = math.cos(pe - pbr), math.sin(pe - pbr)
        # error rates from (18); auxiliary rates (23) without the u - v forcing (it cancels)
        dXe = vx - Vr * c + wz * Ye
        dYe = vy + Vr * s - wz * Xe
        dpe = wz - wr
        dl1, dl3, dl5 = -g.zeta1 * l1 + l2, -g.zeta3 * l3 + l4, -g.zeta5 * l5 + l6
        Xb, Yb, Pb = Xe - l1, Ye - l3, pe - l5  # (24)
        ad1 = Vr * c - wz * Ye - g.zeta1 * l1 - g.K_Xe * Xb  # (29)
        ad2 = -Vr * s + wz * Xe - g.zeta3 * l3 - g.K_Ye * Yb  # (30)
        ad3 = wr - g.zeta5 * l5 - g.K_psie * Pb  # (31)
        Z1, Z2, Z3 = vx - ad1 - l2, vy - ad2 - l4, wz - ad3 - l6  # (26)-(28)
        return locals()

    def modified_errors(self, error, velocity, aux, reference) -> tuple[np.ndarray, np.ndarray]:
        """``((Xbar_e, Ybar_e, psibar_e), (Zbar_1, Zbar_2, Zbar_3))`` of eq. (24) and (26)-(31)."""
        k = self._terms(error, velocity, aux, reference)
        return np.array([k["Xb"], k["Yb"], k["Pb"]]), np.array([k["Z1"], k["Z2"], k["Z3"]])

    def lyapunov(self, error, velocity, aux, reference) -> float:
        """``V2`` of eq. (33): ``(Xbar^2 + Ybar^2 + psibar^2 + Z1^2 + Z2^2 + Z3^2) / 2``."""
        e, Z = self.modified_errors(error, velocity, aux, reference)
        return 0.5 * float(e @ e + Z @ Z)

    def lyapunov_rate_target(self, error, velocity, aux, reference) -> float:
        """Right-hand side of eq. (35) (what ``dV2/dt`` equals under the nominal inputs)."""
        g = self.gains
        (Xb, Yb, Pb), (Z1, Z2, Z3) = self.modified_errors(error, velocity, aux, reference)
        return float(
            -g.K_Xe * Xb**2 - g.K_Ye * Yb**2 - g.K_psie * Pb**2 + Xb * Z1 + Yb * Z2 + Pb * Z3
            - g.K1 * Z1**2 - g.K2 * Z2**2 - g.K3 * Z3**2
        )  # fmt: skip

    # -- eq. (36)-(37), corrected ----------------------------------------------------------
    def gamma(self, error, velocity, aux, reference, *, checked: bool = False) -> np.ndarray:
        """``(Gamma_1, Gamma_2, Gamma_3)`` of eq. (36), derived so that ``dV2/dt`` equals (35).

        The printed (37a), (37b) plus the missing terms ``-zeta_1 dlambda_1 - zeta_2 lambda_2
        - K_Xe dXbar_e - K_1 Zbar_1`` (and the analogous ones); (37c) as printed.
        m/s^2, m/s^2, rad/s^2.
        """
        return self._gamma_of(self._terms(error, velocity, aux, reference, checked=checked))

    def _gamma_of(self, k: dict) -> np.ndarray:
        """:meth:`gamma` from the :meth:`_terms` of its arguments."""
        g = self.gains
        f1, f2, f3 = (float(a) for a in body_terms(k["vx"], k["vy"], k["wz"], self.robot))
        Xe, Ye, wz, Vr, c, s = k["Xe"], k["Ye"], k["wz"], k["Vr"], k["c"], k["s"]
        rel = k["dpe"] - k["dpbr"]
        G1 = (
            -f1 - f3 * Ye + k["dVr"] * c - Vr * s * rel - wz * k["dYe"]  # (37a) as printed
            - g.zeta1 * k["dl1"] - g.zeta2 * k["l2"] - g.K_Xe * (k["dXe"] - k["dl1"]) - g.K1 * k["Z1"]
        )  # fmt: skip
        G2 = (
            -f2 + f3 * Xe - k["dVr"] * s + wz * k["dXe"] - Vr * c * rel  # (37b) as printed
            - g.zeta3 * k["dl3"] - g.zeta4 * k["l4"] - g.K_Ye * (k["dYe"] - k["dl3"]) - g.K2 * k["Z2"]
        )  # fmt: skip
        G3 = (
            -f3 + k["dwr"] - g.zeta5 * k["dl5"] - g.zeta6 * k["l6"]
            - g.K_psie * (k["dpe"] - k["dl5"]) - g.K3 * k["Z3"]
        )  # fmt: skip (37c)
        return np.array([G1, G2, G3])

    def nominal_inputs(self, error, velocity, aux, reference) -> np.ndarray:
        """Nominal inputs ``(v1, v2, v3)`` of eq. (36) in m/s^2, m/s^2, rad/s^2.

        Parameters
        ----------
        error : ``(X_e, Y_e, psi_e)`` in m, m, rad.
        velocity : ``(v_cx, v_cy, omega_z)`` in m/s, m/s, rad/s.
        aux : ``(lambda_1, ..., lambda_6)``.
        reference : ``(V_r, dV_r, psibar_r, dpsibar_r, omega_r, domega_r)``
            (:meth:`ReferenceSample.controller_tuple`).

        Raises
        ------
        ValueError
            On non-finite input, or when the result overflows (states beyond ~1e100).
        """
        return self._nominal(self._checked(error, velocity, aux, reference))[0]

    def _nominal(self, args) -> tuple[np.ndarray, dict]:
        """:meth:`nominal_inputs` of checked arguments, and the :meth:`_terms` it used."""
        overflow = "nominal_inputs: overflow; the state is far outside any physical range"
        try:
            with np.errstate(over="ignore", invalid="ignore"):
                k = self._terms(*args, checked=True)
                G1, G2, G3 = self._gamma_of(k)
                Xe, Ye = args[0][0], args[0][1]
                v = np.array([G1 - Ye * G3, G2 + Xe * G3, G3])  # inverse of the matrix in (36)
        except (OverflowError, ValueError):  # math.cos(inf) from an overflowing angle difference
            raise ValueError(overflow) from None
        if not np.all(np.isfinite(v)):
            raise ValueError(overflow)
        return v, k

    # -- one control step --------------------------------------------------------------------
    def step(self, t: float, measured_state, reference: ReferenceSample) -> FinCommand:
        """One control sample: error (14), nominal inputs (36), allocation (39), auxiliary update.

        The auxiliary system (23) is integrated exactly over ``[t, t + sample_time]`` with
        ``u - v``, ``X_e`` and ``Y_e`` held at their values at ``t`` (the fin command is held over
        the sample, too). ``measured_state = (X, Y, psi, v_cx, v_cy, omega_z)``. Appends the
        step's wall time (s) to ``solve_times`` and a :class:`BacksteppingRecord` to ``history``.
        """
        start = time.perf_counter()
        if not math.isfinite(t):
            raise ValueError("step: t must be finite")
        x = _finite_vector(measured_state, 6, "measured_state")
        if not isinstance(reference, ReferenceSample):
            raise ValueError("step: reference must be a ReferenceSample")
        err = self.error(x, reference)
        ref = reference.controller_tuple()
        aux = self.aux.copy()
        v, k = self._nominal(self._checked(err, x[3:], aux, ref))  # = nominal_inputs(err, x[3:], aux, ref)
        alloc = self.allocator(v, self.robot, scaling=self.scaling, solver=self.solver,
                               **self.allocation_options)  # fmt: skip
        u = _finite_vector(alloc.u, 3, "allocation u")
        aux_next = propagate_auxiliary(aux, u - v, err[0], err[1], self.gains.zetas, self.sample_time)
        modified = np.array([k["Xb"], k["Yb"], k["Pb"]])  # = modified_errors(err, x[3:], aux, ref)
        Z = np.array([k["Z1"], k["Z2"], k["Z3"]])
        biases = [getattr(alloc, name, None) for name in ("gamma0R", "gamma0L")]  # free bias only
        biases = [None if b is None else float(b) for b in biases]
        command = FinCommand(float(alloc.gamma_AR), float(alloc.gamma_AL), float(alloc.zeta_f), 0.0, *biases)
        self.aux = aux_next
        elapsed = time.perf_counter() - start
        self.solve_times.append(elapsed)
        self.history.append(
            BacksteppingRecord(
                t=float(t), error=err, v=v, u=u, aux=aux, aux_next=aux_next.copy(), modified=modified, Z=Z,
                V2=0.5 * float(modified @ modified + Z @ Z), cost=float(alloc.cost),
                allocation_time=float(getattr(alloc, "solve_time", float("nan"))), solve_time=elapsed,
            )
        )  # fmt: skip
        return FinCommand(command.gamma_AR, command.gamma_AL, command.zeta, elapsed, command.gamma0R,
                          command.gamma0L)  # fmt: skip

    def history_arrays(self) -> dict[str, np.ndarray]:
        """``history`` stacked into arrays keyed by the :class:`BacksteppingRecord` field names."""
        if not self.history:
            raise ValueError("history_arrays: no step recorded yet")
        names = [f.name for f in fields(BacksteppingRecord)]
        return {name: np.array([getattr(r, name) for r in self.history]) for name in names}


# --- closed-loop simulation of the averaged model (notebook 04) ------------------------------
def box_saturation(u_max) -> Callable[[np.ndarray], np.ndarray]:
    """A stand-in inner loop: clip each input to ``[-u_max_i, u_max_i]`` (m/s^2, m/s^2, rad/s^2)."""
    bound = _finite_vector(u_max, 3, "u_max")
    if np.any(bound <= 0):
        raise ValueError("box_saturation: bounds must be > 0")
    return lambda v: np.clip(v, -bound, bound)


@dataclass(frozen=True)
class ClosedLoopResult:
    """Averaged-model closed loop: ``t`` (n,), ``x`` (n, 6) states, ``aux`` (n, 6), ``error``
    (n, 3), ``modified`` (n, 3), ``Z`` (n, 3), ``v``, ``u`` (n, 3) inputs, ``V2`` (n,)."""

    t: np.ndarray
    x: np.ndarray
    aux: np.ndarray
    error: np.ndarray
    modified: np.ndarray
    Z: np.ndarray
    v: np.ndarray
    u: np.ndarray
    V2: np.ndarray


def simulate_closed_loop(
    controller: Backstepping,
    reference: Callable[[float], ReferenceSample],
    state0,
    duration: float,
    realise: Callable[[np.ndarray], np.ndarray] | None = None,
    dt: float = 0.05,
    continuous: bool = True,
    record_dt: float | None = None,
) -> ClosedLoopResult:
    """Simulate the averaged model (10) in closed loop with the outer loop, RK4 with step ``dt``.

    ``realise(v) -> u`` is the inner loop's stand-in (``None``: ``u = v``). ``continuous=True``:
    ``v`` is re-evaluated at every RK4 stage and the auxiliary system (23) integrated with the
    plant (the setting of the Lyapunov analysis, where ``dV2/dt`` equals (35)).
    ``continuous=False``: ``v, u`` are held over each ``controller.sample_time`` and the auxiliary
    system (23) integrated with ``u - v``, ``X_e``, ``Y_e`` held at the sample's values, as in
    :meth:`Backstepping.step`. Starts from and leaves ``controller.aux``. Rows are recorded
    every ``record_dt`` s (default ``dt``; rounded to a multiple of ``dt``); ``v, u`` in a row
    are those acting at that instant.
    """
    if not (math.isfinite(duration) and duration > 0 and math.isfinite(dt) and dt > 0):
        raise ValueError("simulate_closed_loop: duration and dt must be > 0")
    every = 1 if record_dt is None else max(1, round(record_dt / dt))
    realise = (lambda v: v) if realise is None else realise
    robot, z = controller.robot, controller.gains.zetas
    n = math.ceil(duration / dt - 1e-9)
    x = np.concatenate([_finite_vector(state0, 6, "state0"), controller.aux])
    rows = []

    def evaluate(t, y):
        r = reference(t)
        e = tracking_error(y[:3], r.X_r, r.Y_r, r.psi_r)
        ref = r.controller_tuple()
        return e, ref, controller.nominal_inputs(e, y[3:6], y[6:], ref)

    def inputs(t, y, held):
        """(v, u, X_e, Y_e) driving the plant and (23): live, or held over the sample."""
        if held is not None:
            return held
        e, _, v = evaluate(t, y)
        return v, np.asarray(realise(v), dtype=float), e[0], e[1]

    def rhs(t, y, held):
        v, u, Xe, Ye = inputs(t, y, held)
        return np.concatenate([averaged_rhs(y[:6], u, robot), auxiliary_rhs(y[6:], u - v, Xe, Ye, z)])

    held = None
    next_sample = 0.0
    for i in range(n + 1):
        t = i * dt
        if not continuous and t >= next_sample - 1e-9:
            held = inputs(t, x, None)
            next_sample += controller.sample_time
        if i % every == 0 or i == n:
            r = reference(t)
            e = tracking_error(x[:3], r.X_r, r.Y_r, r.psi_r)
            v, u, _, _ = inputs(t, x, held)
            mod, Z = controller.modified_errors(e, x[3:6], x[6:], r.controller_tuple())
            rows.append((t, x.copy(), e, mod, Z, v, u, 0.5 * float(mod @ mod + Z @ Z)))
        if i == n:
            break
        k1 = rhs(t, x, held)
        k2 = rhs(t + dt / 2, x + dt / 2 * k1, held)
        k3 = rhs(t + dt / 2, x + dt / 2 * k2, held)
        k4 = rhs(t + dt, x + dt * k3, held)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    controller.aux = x[6:].copy()
    arr = [np.array(c) for c in zip(*rows, strict=True)]
    return ClosedLoopResult(
        t=arr[0], x=arr[1][:, :6], aux=arr[1][:, 6:], error=arr[2], modified=arr[3], Z=arr[4],
        v=arr[5], u=arr[6], V2=arr[7],
    )  # fmt: skip


def unrealised(v, u, u_range, rel: float = 0.01) -> np.ndarray:
    """Which requested inputs the inner loop could not realise.

    ``v, u``: arrays ``(n, 3)`` (or ``(3,)``) of nominal and realised inputs (m/s^2, m/s^2,
    rad/s^2); ``u_range``: the attainable range per component, e.g. ``np.ptp(attainable, axis=0)``.
    Returns a boolean array ``(n,)``: True where some ``|u_i - v_i| > rel * u_range_i``.
    """
    v = np.atleast_2d(np.asarray(v, dtype=float))
    u = np.atleast_2d(np.asarray(u, dtype=float))
    scale = _finite_vector(u_range, 3, "u_range")
    if v.shape != u.shape or v.shape[1] != 3 or np.any(scale <= 0) or not rel > 0:
        raise ValueError("unrealised: v, u must be (n, 3) alike, u_range > 0 and rel > 0")
    return np.any(np.abs(u - v) > rel * scale, axis=1)


def v2_increase(result: ClosedLoopResult, switch_times=(), window: float = 0.1) -> float:
    """Largest increase of ``V2`` between consecutive records, ignoring records within
    ``window`` s after a reference switch (where ``omega_r`` steps and ``Zbar_3`` jumps)."""
    t = result.t[1:]
    sw = np.asarray(switch_times, dtype=float).reshape(-1)
    near = np.any((t[:, None] - sw[None, :] >= -1e-9) & (t[:, None] - sw[None, :] <= window), axis=1)
    d = np.diff(result.V2)[~near]
    return float(d.max()) if d.size else 0.0


def mask_intervals(t, mask) -> list[tuple[float, float]]:
    """Maximal runs of ``True`` in ``mask`` as ``[(t_first, t_last), ...]`` (s), for reporting
    when the requested inputs left the attainable set."""
    t = np.asarray(t, dtype=float)
    m = np.asarray(mask, dtype=bool)
    if t.shape != m.shape or t.ndim != 1:
        raise ValueError("mask_intervals: t and mask must be 1-D arrays of equal length")
    edges = np.diff(np.concatenate([[0], m.astype(int), [0]]))
    starts, stops = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1
    return [(float(t[a]), float(t[b])) for a, b in zip(starts, stops, strict=True)]
