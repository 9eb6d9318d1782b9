"""The problem (39) for one robot, bias, period and scaling: bounds, fin inputs, the result type.

:class:`Allocation` is what every solver returns; the problem context evaluates eq. (11)-(13)
(:func:`fishlab.fins.averaged_fin_forces_array`) times the scaling ``K`` exactly as
:func:`fishlab.model.fin_inputs` does, and is cached per (robot, scaling, bias, period).
:func:`attainable_set` and :func:`random_targets` sample the inputs the fins can produce.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from fishlab.control.allocation.settings import AllocationSettings
from fishlab.control.common import FinCommand
from fishlab.fins import averaged_fin_forces_array, averaged_fin_forces_floats
from fishlab.model import BeatPair, Scaling, UnitScaling
from fishlab.params import FinBeat, RobotParams

__all__ = ["Allocation", "allocation_cost", "attainable_set", "random_targets"]


# --- result ----------------------------------------------------------------------------------
@dataclass(frozen=True)
class Allocation:
    """Result of the fin-parameter allocation (39).

    Attributes
    ----------
    gamma_AR, gamma_AL : float
        Right and left amplitudes in rad, within ``[0, gamma_A,max]``.
    zeta_f : float
        Common power-to-recovery ratio, within ``[zeta_min, zeta_max]``.
    cost : float
        Value of (39) at the returned parameters, with the weights used.
    u : ndarray, shape (3,)
        Realised inputs (eq. 19-21) of the returned beats, ``fin_inputs`` of them with the same
        scaling: m/s^2, m/s^2, rad/s^2 (read-only).
    solve_time : float
        Wall-clock seconds of the whole call.
    solver : str
        ``"fast"``, ``"ga"``, ``"scipy"`` or ``"reference"``.
    min_cost : float
        The least cost (39) the solver found; ``cost`` exceeds it (by at most the band of
        ``[tie_break]``, decision 8) when a solution of smaller amplitude was preferred.
    gamma0R, gamma0L : float or None
        Biases in rad chosen by the free-bias allocation (``bias="free"``, beyond the paper);
        None: the fixed bias of the call (the paper's problem).
    """

    gamma_AR: float
    gamma_AL: float
    zeta_f: float
    cost: float
    u: np.ndarray
    solve_time: float
    solver: str
    min_cost: float = math.nan
    gamma0R: float | None = None
    gamma0L: float | None = None

    def command(self) -> FinCommand:
        """This allocation as a :class:`fishlab.control.common.FinCommand` (with its biases if free)."""
        return FinCommand(self.gamma_AR, self.gamma_AL, self.zeta_f, self.solve_time,
                          self.gamma0R, self.gamma0L)  # fmt: skip


# --- the problem (39) for one robot / bias / period / scaling -----------------------------------
class ProblemContext:
    """Bounds, fin evaluation (official eq. 11-13 times K) and the fast solver's tables."""

    def __init__(self, robot: RobotParams, scaling, gamma0: float, period: float):
        if not isinstance(robot, RobotParams):
            raise ValueError(f"robot must be a RobotParams, got {type(robot).__name__}")
        for name, value in (("gamma0", gamma0), ("period", period)):
            if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
                raise ValueError(f"allocate: {name} = {value!r} must be a finite number")
        if period <= 0:
            raise ValueError(f"allocate: period = {period!r} s must be > 0")
        if not robot.servo_min < gamma0 < robot.servo_max:
            raise ValueError(f"allocate: gamma0 = {gamma0!r} rad lies outside the servo range")
        if scaling is not None and not callable(getattr(scaling, "factors", None)):
            raise ValueError("allocate: scaling must be None or have a factors(beat, side) method")
        self.robot = robot
        self.scaling = None if isinstance(scaling, UnitScaling) else scaling
        self.gamma0 = float(gamma0)
        self.period = float(period)
        # the amplitude bound of section IV-B, tightened if a non-default bias would sweep the fin
        # outside the servo range (never the case for the paper's 45 deg bias and 40 deg bound)
        self.amp_max = min(robot.amplitude_max, gamma0 - robot.servo_min, robot.servo_max - gamma0)
        # with free biases (beyond the paper) the servo range bounds each fin's sweep instead
        self.amp_max_free = robot.amplitude_max
        self.zeta_min = robot.zeta_min
        self.zeta_max = robot.zeta_max
        self.cache: dict = {}

    # official per-fin inputs (eq. 11-13 via fishlab.fins, times K) on a grid
    def fin_tables(self, amplitudes: np.ndarray, zetas: np.ndarray):
        """Right and left fin inputs, arrays ``(n_zeta, n_amp, 3)``, and the K tables."""
        fx, fy, tau = averaged_fin_forces_array(
            self.gamma0, amplitudes[None, :], self.period, zetas[:, None], self.robot
        )
        right = np.stack([fx, fy, tau], axis=-1)
        left = right * np.array([1.0, -1.0, -1.0])
        if self.scaling is None:
            return right, left, None, None
        k_right = np.empty_like(right)
        k_left = np.empty_like(left)
        for i, z in enumerate(zetas):
            for j, amp in enumerate(amplitudes):
                beat = FinBeat(self.gamma0, float(amp), self.period, float(z))
                k_right[i, j] = self._factors(beat, "right")
                k_left[i, j] = self._factors(beat, "left")
        return right * k_right, left * k_left, k_right, k_left

    def _factors(self, beat: FinBeat, side: str) -> np.ndarray:
        k = np.asarray(self.scaling.factors(beat, side), dtype=float)
        if k.shape != (3,) or not np.all(np.isfinite(k)):
            raise ValueError(f"scaling.factors({beat}, {side!r}) must return 3 finite numbers, got {k!r}")
        return k

    def _factor_values(self, beat: FinBeat, side: str) -> tuple[float, float, float]:
        """:meth:`_factors` as three floats (the same values; a tuple of floats is checked without
        NumPy, anything else as there)."""
        k = self.scaling.factors(beat, side)
        if type(k) is tuple and len(k) == 3 and all(type(x) is float and math.isfinite(x) for x in k):
            return k
        k0, k1, k2 = self._factors(beat, side).tolist()
        return k0, k1, k2

    def inputs(self, amp_r, amp_l, zeta) -> np.ndarray:
        """Inputs ``u`` (n, 3) for arrays of ``(gamma_AR, gamma_AL, zeta_f)`` (official)."""
        amp_r, amp_l, zeta = (np.atleast_1d(np.asarray(x, dtype=float)) for x in (amp_r, amp_l, zeta))
        fx, fy, tau = averaged_fin_forces_array(
            self.gamma0, np.stack([amp_r, amp_l]), self.period, zeta[None, :], self.robot
        )
        right = np.stack([fx[0], fy[0], tau[0]], axis=-1)
        left = np.stack([fx[1], -fy[1], -tau[1]], axis=-1)
        if self.scaling is not None:
            for n in range(right.shape[0]):
                z = float(zeta[n])
                right[n] *= self._factors(FinBeat(self.gamma0, float(amp_r[n]), self.period, z), "right")
                left[n] *= self._factors(FinBeat(self.gamma0, float(amp_l[n]), self.period, z), "left")
        return right + left

    def _scaled_input(self, amp_r: float, amp_l: float, zeta: float) -> np.ndarray:
        """``inputs(amp_r, amp_l, zeta)[0]`` for one beat pair and a scaling: the same call of
        eq. (11)-(13) (same array shapes) and the same products and sums, without the array
        assembly (bitwise the same numbers)."""
        (fxr, fyr, taur), (fxl, fyl, taul) = averaged_fin_forces_floats(
            self.gamma0, (amp_r, amp_l), self.period, zeta, self.robot
        )  # bitwise averaged_fin_forces_array(gamma0, [[amp_r], [amp_l]], period, [[zeta]], robot)
        kr = self._factor_values(FinBeat(self.gamma0, amp_r, self.period, zeta), "right")
        kl = self._factor_values(FinBeat(self.gamma0, amp_l, self.period, zeta), "left")
        return np.array([fxr * kr[0] + fxl * kl[0], fyr * kr[1] + -fyl * kl[1], taur * kr[2] + -taul * kl[2]])

    def clip(self, amp_r, amp_l, zeta):
        return (
            min(max(float(amp_r), 0.0), self.amp_max),
            min(max(float(amp_l), 0.0), self.amp_max),
            min(max(float(zeta), self.zeta_min), self.zeta_max),
        )

    def finish(self, amp_r, amp_l, zeta, v, w, solver, t_start, min_cost=None) -> Allocation:
        """The returned :class:`Allocation`, with the realised ``u`` of the (clipped) beats.

        ``u`` is eq. (19)-(21) exactly as :func:`fishlab.model.fin_inputs` computes it for the
        returned beats (same function, same operations; the tests check equality).
        ``min_cost`` None: the cost of these beats.
        """
        amp_r, amp_l, zeta = self.clip(amp_r, amp_l, zeta)
        if self.scaling is None:  # one call for both fins; the same sums as fin_inputs
            fx, fy, tau = averaged_fin_forces_array(
                self.gamma0, np.array([amp_r, amp_l]), self.period, zeta, self.robot
            )
            u = np.array([fx[0] + fx[1], fy[0] + -fy[1], tau[0] + -tau[1]])
        else:
            u = self._scaled_input(amp_r, amp_l, zeta)
        u.setflags(write=False)
        cost = float(np.dot(w, (u - v) ** 2))
        min_cost = cost if min_cost is None else min(float(min_cost), cost)
        return Allocation(amp_r, amp_l, zeta, cost, u, time.perf_counter() - t_start, solver, min_cost)

    def beats(self, allocation: Allocation) -> BeatPair:
        """The fin beats of an allocation (this context's bias and period)."""
        return BeatPair(
            FinBeat(self.gamma0, allocation.gamma_AR, self.period, allocation.zeta_f),
            FinBeat(self.gamma0, allocation.gamma_AL, self.period, allocation.zeta_f),
        )


_CONTEXTS: dict = {}
_CONTEXT_CACHE_SIZE = 16


def problem_context(robot, scaling, gamma0, period) -> ProblemContext:
    """Cached problem context (the fast solver's tables are built once per robot and scaling).

    The scaling object is assumed immutable (its ``factors`` a fixed function).
    """
    key = (robot, id(scaling), gamma0, period)
    hit = _CONTEXTS.get(key)
    if hit is not None and hit[0] is scaling:
        return hit[1]
    ctx = ProblemContext(robot, scaling, gamma0, period)
    if len(_CONTEXTS) >= _CONTEXT_CACHE_SIZE:
        _CONTEXTS.pop(next(iter(_CONTEXTS)))
    _CONTEXTS[key] = (scaling, ctx)
    return ctx


def check_target(v) -> np.ndarray:
    try:
        arr = np.array(v, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"allocate: v must be 3 finite numbers, got {v!r}") from None
    if arr.shape != (3,):
        raise ValueError(f"allocate: v must have shape (3,), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"allocate: v must be finite, got {arr!r}")
    return arr


def check_weights(weights, settings: AllocationSettings) -> np.ndarray:
    if weights is None:
        return settings.weights
    try:
        w = np.array(weights, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"allocate: weights must be (Q_x, Q_y, Q_w), got {weights!r}") from None
    if w.shape != (3,) or not np.all(np.isfinite(w)) or np.any(w <= 0):
        raise ValueError(f"allocate: weights must be 3 finite positive numbers, got {weights!r}")
    return w


def check_seed(seed, settings: AllocationSettings) -> int:
    if seed is None:
        return settings.ga_seed
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"allocate: seed must be a non-negative integer, got {seed!r}")
    return int(seed)


def allocation_cost(u, v, weights=None) -> float:
    """Cost (39) of inputs ``u`` for the target ``v``: ``sum(Q * (u - v)^2)``.

    ``weights=None`` uses ``(Q_x, Q_y, Q_w)`` of ``data/allocation.toml``.
    """
    u = check_target(u)
    v = check_target(v)
    w = check_weights(weights, AllocationSettings.default())
    return float(np.dot(w, (u - v) ** 2))


# --- the structure of (11)-(13) the fast solver and the reference exploit ------------------
def structure_coefficients(ctx: ProblemContext) -> np.ndarray:
    """``C[m, 0, :]`` (h part) and ``C[m, 1, :]`` (k part) of the right fin's input ``m``.

    ``u_m(a, zeta) = h (C[m,0,0] a + C[m,0,1] a^2) + k (C[m,1,0] a + C[m,1,1] a^2)`` with
    ``a = gamma_A^2``, ``h = (zeta^2-1)/zeta``, ``k = (1+zeta)^2/zeta``: the structure of
    (11)-(13) (eq. 11 and 13 have no k part). Read off ``averaged_fin_forces_array`` at two
    amplitudes and two zetas, then verified on a grid; raises ``RuntimeError`` if the fin model
    no longer has this structure.
    """
    a_nodes = np.array([0.5, 1.0]) * ctx.amp_max**2
    amps = np.sqrt(a_nodes)

    def right(z):
        fx, fy, tau = averaged_fin_forces_array(ctx.gamma0, amps, ctx.period, z, ctx.robot)
        return np.stack([fx, fy, tau])  # (3, 2)

    vander = np.stack([a_nodes, a_nodes**2], axis=1)  # rows: nodes, cols: (a, a^2)
    at_one = right(1.0)  # h = 0, k = 4
    k_part = np.linalg.solve(vander, at_one.T / 4.0).T  # (3, 2)
    z2 = 2.0
    h2, k2 = (z2**2 - 1) / z2, (1 + z2) ** 2 / z2
    h_part = np.linalg.solve(vander, (right(z2) - k2 * (k_part @ vander.T)).T / h2).T
    coef = np.stack([h_part, k_part], axis=1)  # (3, 2, 2)
    # verify
    zs = np.exp(np.linspace(math.log(ctx.zeta_min), math.log(ctx.zeta_max), 7))
    a = np.linspace(0.0, ctx.amp_max**2, 9)
    fx, fy, tau = averaged_fin_forces_array(
        ctx.gamma0, np.sqrt(a)[None, :], ctx.period, zs[:, None], ctx.robot
    )
    official = np.stack([fx, fy, tau], axis=-1)
    h = ((zs**2 - 1) / zs)[:, None, None]
    k = ((1 + zs) ** 2 / zs)[:, None, None]
    poly_h = coef[None, None, :, 0, 0] * a[None, :, None] + coef[None, None, :, 0, 1] * a[None, :, None] ** 2
    poly_k = coef[None, None, :, 1, 0] * a[None, :, None] + coef[None, None, :, 1, 1] * a[None, :, None] ** 2
    model = h * poly_h + k * poly_k
    scale = np.max(np.abs(official), axis=(0, 1)) + 1e-300
    if np.max(np.abs(model - official) / scale) > 1e-9:
        raise RuntimeError(
            "allocation: averaged_fin_forces_array is no longer quadratic in gamma_A^2 with the "
            "(zeta^2-1)/zeta, (1+zeta)^2/zeta structure; the fast allocator must be updated"
        )
    return coef


def attainable_set(robot: RobotParams, scaling: Scaling | None = None, n: int = 21, gamma0=None,
                   period=None) -> np.ndarray:  # fmt: skip
    """Inputs ``u = (u1, u2, u3)`` (eq. 19-21; m/s^2, m/s^2, rad/s^2) the two fins produce.

    Evaluated on an ``n x n x n`` grid of ``(gamma_AR, gamma_AL, zeta_f)``: amplitudes uniform
    in ``[0, gamma_A,max]``, ``zeta_f`` uniform in ``log zeta_f`` over ``[zeta_min, zeta_max]``.

    Returns
    -------
    ndarray, shape (n**3, 3)
        Rows ordered with ``zeta_f`` slowest, then ``gamma_AR``, then ``gamma_AL``.
    """
    if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 2:
        raise ValueError(f"attainable_set: n must be an integer >= 2, got {n!r}")
    ctx = problem_context(robot, scaling, robot.gamma0 if gamma0 is None else gamma0,
                   robot.period if period is None else period)  # fmt: skip
    amps = np.linspace(0.0, ctx.amp_max, int(n))
    zs = np.exp(np.linspace(math.log(ctx.zeta_min), math.log(ctx.zeta_max), int(n)))
    zs[0], zs[-1] = ctx.zeta_min, ctx.zeta_max
    right, left, _, _ = ctx.fin_tables(amps, zs)
    return (right[:, :, None, :] + left[:, None, :, :]).reshape(-1, 3)


def random_targets(robot: RobotParams, n: int, seed: int, scaling: Scaling | None = None) -> np.ndarray:
    """``n`` seeded test targets ``v`` (rows; m/s^2, m/s^2, rad/s^2) for allocators.

    A mix, in this order, repeating: exactly producible targets (``u`` of a random feasible
    fin setting, amplitudes and ``log zeta_f`` uniform), targets within twice the attainable
    range per axis, far outside it (100 times), and producible targets perturbed by 1 % of
    the range. The ranges are those of :func:`attainable_set`.
    """
    if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 1:
        raise ValueError(f"random_targets: n must be a positive integer, got {n!r}")
    rng = np.random.default_rng(seed)
    ctx = problem_context(robot, scaling, robot.gamma0, robot.period)
    span = np.max(np.abs(attainable_set(robot, scaling, n=9)), axis=0)
    out = np.empty((int(n), 3))
    for m in range(int(n)):
        kind = m % 4
        amp = rng.uniform(0.0, ctx.amp_max, size=2)
        zeta = math.exp(rng.uniform(math.log(ctx.zeta_min), math.log(ctx.zeta_max)))
        producible = ctx.inputs(amp[0], amp[1], zeta)[0]
        if kind == 0:
            out[m] = producible
        elif kind == 1:
            out[m] = rng.uniform(-2.0, 2.0, size=3) * span
        elif kind == 2:
            out[m] = rng.uniform(-100.0, 100.0, size=3) * span
        else:
            out[m] = producible + 0.01 * rng.normal(size=3) * span
    return out
