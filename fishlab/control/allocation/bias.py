"""BEYOND THE PAPER: the allocation with the fin biases ``gamma_0R, gamma_0L`` as decision variables.

The paper fixes ``gamma_0R``, ``gamma_0L`` (section III-B, "to ease the discussion, in this work,
we fix gamma_0R, gamma_0L, T_pR, and T_pL"). With a fixed bias a fin's averaged force points in a
fixed direction, so the sway input ``u2`` is tied to the yaw input ``u3`` and cannot be commanded
on its own. Freeing the biases tilts each fin's force: ``allocate(v, robot, bias="free")``
minimises (39) over ``(gamma_AR, gamma_AL, zeta_f, gamma_0R, gamma_0L)``, with the amplitude
bounds of section IV-B and each fin's sweep ``[gamma_0 - gamma_A, gamma_0 + gamma_A]`` inside the
servo range (``[servo]`` of ``data/robot.toml``).

**Force model.** (11)-(13) are the cycle averages of the reduced blade element with ``sin`` and
``cos`` of the fin angle expanded to third and second order about 0 (docs/design.md, decision 3);
the expansion holds near the paper's bias but not over the servo range (at ``gamma_0 = 90 deg``
(12) has the wrong sign, at 140 deg (11) vanishes). This solver therefore uses the untruncated
averages of the same reduced model, :func:`fishlab.fins.averaged_fin_forces_array` with
``exact=True`` (``gamma_A J_1(gamma_A)`` and ``sin gamma_0``, ``cos gamma_0``; they differ from
(11)-(13) by less than 0.5 % at 45 deg), and ``Allocation.u`` is that model's input. K = 1 only:
the identified scaling functions hold at the one bias they were identified at.

**Solution.** Per fin the force is ``C h(zeta) G(gamma_A) (sin gamma_0 / m1, cos gamma_0 / m2,
C_p sin gamma_0 / J3)`` with ``h = (zeta^2 - 1) / zeta`` and ``G = gamma_A J_1(gamma_A)``
(increasing on the amplitude range). The set of forces a fin can produce at a given ``h`` grows
with ``|h|`` (a force at ``h'`` is reached at ``h`` with a smaller amplitude, and a smaller
amplitude leaves more room for the bias), so both the least cost and the least amplitude are at
``zeta_f = zeta_max`` or ``zeta_min`` (the sign of ``h``): both are solved and the better taken.
For each, SciPy's SLSQP minimises (39) over ``(gamma_AR, gamma_0R, gamma_AL, gamma_0L)`` with the
linear sweep constraints and exact gradients, from several starts (the least-squares forces
mapped to amplitude and bias, the fixed-bias solution of the fast solver, single-fin beats;
:func:`_starts`); then, with the tie-break (decision 8), SLSQP
minimises ``gamma_AR^2 + gamma_AL^2`` within the band of the least cost.
"""

from __future__ import annotations

import math
import time

import numpy as np
from scipy.optimize import brentq, minimize
from scipy.special import j0, j1

from fishlab.control.allocation import tiebreak
from fishlab.control.allocation.fast import solve_fast
from fishlab.control.allocation.problem import Allocation, ProblemContext
from fishlab.control.allocation.settings import AllocationSettings
from fishlab.fins import averaged_fin_forces_array

__all__ = ["solve_free_bias", "free_bias_inputs"]


def _constants(ctx: ProblemContext) -> np.ndarray:
    """``(c1, c2, c3)``: the inputs of one right fin are ``c * h G(gamma_A) * (sin, cos, sin)(gamma_0)``.

    Read off :func:`fishlab.fins.averaged_fin_forces_array` (``exact=True``) and verified on a
    grid of amplitudes, biases and ``zeta``; ``RuntimeError`` if the model changed shape.
    """
    key = "free_bias_constants"
    if key in ctx.cache:
        return ctx.cache[key]
    r = ctx.robot
    g_a, g0, z = 0.5, 1.0, 2.0
    fx, fy, tau = averaged_fin_forces_array(g0, g_a, ctx.period, z, r, exact=True)
    base = (z * z - 1.0) / z * g_a * float(j1(g_a))
    c = np.array([float(fx) / (base * math.sin(g0)), float(fy) / (base * math.cos(g0)),
                  float(tau) / (base * math.sin(g0))])  # fmt: skip
    amps = np.linspace(0.05, ctx.amp_max, 5)[:, None, None]
    biases = np.linspace(0.2, math.pi - 0.2, 7)[None, :, None]
    zs = np.geomspace(ctx.zeta_min, ctx.zeta_max, 5)[None, None, :]
    fx, fy, tau = averaged_fin_forces_array(biases, amps, ctx.period, zs, r, exact=True)
    hg = (zs * zs - 1.0) / zs * amps * j1(amps)
    model = np.stack([c[0] * hg * np.sin(biases), c[1] * hg * np.cos(biases), c[2] * hg * np.sin(biases)])
    official = np.stack(np.broadcast_arrays(fx, fy, tau))
    scale = np.max(np.abs(official), axis=(1, 2, 3))[:, None, None, None]
    if np.max(np.abs(model - official) / scale) > 1e-9:
        raise RuntimeError("free-bias allocation: the exact averaged forces no longer have the form "
                           "h(zeta) gamma_A J1(gamma_A) (sin, cos, sin)(gamma_0)")  # fmt: skip
    ctx.cache[key] = c
    return c


def free_bias_inputs(ctx: ProblemContext, amp_r, amp_l, zeta, bias_r, bias_l) -> np.ndarray:
    """Inputs ``u`` (eq. 19-21, K = 1) of the untruncated averaged forces of both fins, shape (3,)."""
    fx, fy, tau = averaged_fin_forces_array(np.array([bias_r, bias_l]), np.array([amp_r, amp_l]), ctx.period,
                                            zeta, ctx.robot, exact=True)  # fmt: skip
    return np.array([fx[0] + fx[1], fy[0] - fy[1], tau[0] - tau[1]])


def _amplitude_for(g_target: float, amp_max: float) -> float:
    """``gamma_A`` with ``gamma_A J_1(gamma_A) = g_target`` on ``[0, amp_max]`` (clipped)."""
    g_max = amp_max * float(j1(amp_max))
    if g_target <= 0.0:
        return 0.0
    if g_target >= g_max:
        return amp_max
    return brentq(lambda a: a * float(j1(a)) - g_target, 0.0, amp_max, xtol=1e-14)


def solve_free_bias(ctx: ProblemContext, v, w, settings: AllocationSettings, t_start,
                    tie_break: bool = True) -> Allocation:  # fmt: skip
    """The free-bias allocation (see the module docstring); ``Allocation.gamma0R``, ``gamma0L`` set."""
    if ctx.scaling is not None:
        raise ValueError("allocate(bias='free') needs scaling=None (K = 1): the identified scaling "
                         "functions hold only at the bias they were identified at")  # fmt: skip
    c = _constants(ctx)
    # the paper's problem first: its solution is a start (the free set contains the fixed bias)
    fixed = solve_fast(ctx, v, w, settings, t_start, tie_break=False) if ctx.amp_max > 0.0 else None
    amp_max, s_min, s_max = ctx.amp_max_free, ctx.robot.servo_min, ctx.robot.servo_max
    bounds = [(0.0, amp_max), (s_min, s_max), (0.0, amp_max), (s_min, s_max)]
    # sweeps inside the servo range: gamma0 - gammaA >= s_min, s_max - gamma0 - gammaA >= 0
    lin = np.array([[-1.0, 1.0, 0.0, 0.0], [-1.0, -1.0, 0.0, 0.0],
                    [0.0, 0.0, -1.0, 1.0], [0.0, 0.0, -1.0, -1.0]])  # fmt: skip
    lin_b = np.array([-s_min, s_max, -s_min, s_max])
    sweep = {"type": "ineq", "fun": lambda x: lin @ x + lin_b, "jac": lambda x: lin}

    best = None
    inputs_of = {}
    for zeta in (ctx.zeta_max, ctx.zeta_min):
        h = (zeta * zeta - 1.0) / zeta

        def inputs(x, h=h):
            g_r, g_l = x[0] * j1(x[0]), x[2] * j1(x[2])
            sr, cr, sl, cl = math.sin(x[1]), math.cos(x[1]), math.sin(x[3]), math.cos(x[3])
            u = np.array([c[0] * h * (g_r * sr + g_l * sl), c[1] * h * (g_r * cr - g_l * cl),
                          c[2] * h * (g_r * sr - g_l * sl)])  # fmt: skip
            dg_r, dg_l = x[0] * j0(x[0]), x[2] * j0(x[2])  # d(a J1(a))/da = a J0(a)
            jac = np.array([
                [c[0] * h * dg_r * sr, c[0] * h * g_r * cr, c[0] * h * dg_l * sl, c[0] * h * g_l * cl],
                [c[1] * h * dg_r * cr, -c[1] * h * g_r * sr, -c[1] * h * dg_l * cl, c[1] * h * g_l * sl],
                [c[2] * h * dg_r * sr, c[2] * h * g_r * cr, -c[2] * h * dg_l * sl, -c[2] * h * g_l * cl],
            ])  # fmt: skip
            return u, jac

        def cost(x, inputs=inputs):
            u, jac = inputs(x)
            r = u - v
            return float(np.dot(w, r * r)), 2.0 * (w * r) @ jac

        inputs_of[zeta] = inputs

        starts, fixed_start = _starts(v, c, h, ctx, amp_max, s_min, s_max, fixed)
        # SLSQP from the fixed-bias solution (if it has this sign) and the other starts of least cost
        starts.sort(key=lambda x: cost(x)[0])
        starts = starts[:_N_SLSQP] + ([] if fixed_start is None else [fixed_start])
        for x0 in starts:
            res = minimize(cost, x0, jac=True, method="SLSQP", bounds=bounds, constraints=[sweep],
                           options={"ftol": 1e-15, "maxiter": 200})  # fmt: skip
            x = _feasible(res.x, amp_max, s_min, s_max)
            f = cost(x)[0]
            if best is None or f < best[0] * (1.0 - 1e-12) or (
                f <= best[0] * (1.0 + 1e-12) and x[0] ** 2 + x[2] ** 2 < best[1][0] ** 2 + best[1][2] ** 2
            ):
                best = (f, x, zeta, cost)
    j_min, x, zeta, cost = best
    if tie_break and tiebreak.enabled(settings):
        x = _least_amplitude(x, cost, inputs_of[zeta], tiebreak.band(j_min, settings), j_min, bounds, sweep)
    for i in (0, 2):  # a still fin's bias does nothing: it rests at the fixed bias
        if x[i] == 0.0:
            x[i + 1] = ctx.gamma0
    u = free_bias_inputs(ctx, x[0], x[2], zeta, x[1], x[3])
    u.setflags(write=False)
    f = float(np.dot(w, (u - v) ** 2))
    return Allocation(float(x[0]), float(x[2]), float(zeta), f, u, time.perf_counter() - t_start, "free-bias",
                      min(j_min, f), float(x[1]), float(x[3]))  # fmt: skip


_N_SLSQP = 3  # SLSQP runs from the starts of least cost (and from the fixed-bias solution)


def _least_amplitude(x, cost, inputs, j_tol, j_min, bounds, sweep) -> np.ndarray:
    """The tie-break of the free-bias allocation: least ``gamma_AR^2 + gamma_AL^2`` from ``x``.

    First with the minimiser's inputs ``u(x)`` held exactly (SLSQP with the three equalities,
    well conditioned where the band's own constraint is not: at the minimiser the gradient of
    the cost vanishes): the free biases leave a family of solutions with the same inputs and cost.
    Then, where the cost's gradient there does not vanish (a target outside the attainable set),
    within the band ``J <= j_tol`` itself (the constraint scaled by the band's width). Each
    result is kept only if it lies in the band and has less amplitude.
    """

    def amp(y):
        return y[0] ** 2 + y[2] ** 2, np.array([2.0 * y[0], 0.0, 2.0 * y[2], 0.0])

    u_star = inputs(x)[0]
    same = {"type": "eq", "fun": lambda y: inputs(y)[0] - u_star, "jac": lambda y: inputs(y)[1]}
    width = max(j_tol - j_min, 1e-300)
    band = {"type": "ineq", "fun": lambda y: (j_tol - cost(y)[0]) / width,
            "jac": lambda y: -cost(y)[1] / width}  # fmt: skip
    best = x
    for constraint in (same, band):
        if constraint is band and not np.any(cost(best)[1] != 0.0):
            break
        res = minimize(amp, best, jac=True, method="SLSQP", bounds=bounds, constraints=[sweep, constraint],
                       options={"ftol": 1e-14, "maxiter": 200})  # fmt: skip
        y = _feasible(res.x, bounds[0][1], bounds[1][0], bounds[1][1])
        if cost(y)[0] <= j_tol and amp(y)[0] < amp(best)[0]:
            best = y
    return best


def _feasible(x, amp_max, s_min, s_max) -> np.ndarray:
    """``x`` projected into the box and the sweep constraints (amplitudes shrunk if needed)."""
    x = np.array(x, dtype=float)
    for i in (0, 2):
        x[i] = min(max(x[i], 0.0), amp_max)
        x[i + 1] = min(max(x[i + 1], s_min), s_max)
        room = min(x[i + 1] - s_min, s_max - x[i + 1])
        x[i] = min(x[i], max(room, 0.0))
    return x


def _starts(v, c, h, ctx, amp_max, s_min, s_max, fixed=None):
    """SLSQP starts: the least-squares fin forces (three splits of the free sway combination),
    mapped to amplitude and bias; both fins at half amplitude at the fixed bias and at 90 deg;
    one fin at full amplitude (three biases), the other still; the fixed-bias solution
    ``fixed`` (an :class:`Allocation`) with its forces reproduced at this ``|h|``, returned
    apart (None when its ``zeta_f`` pushes the other way). Returns ``(starts, fixed_start)``."""
    # forces P_i = h G_i (sin, cos)(gamma_0i): u1 = c1 (Xr + Xl), u3 = c3 (Xr - Xl), u2 = c2 (Yr - Yl)
    xs, xd = v[0] / c[0], v[2] / c[2]
    x_r, x_l = 0.5 * (xs + xd), 0.5 * (xs - xd)
    y_d = v[1] / c[1]
    out = []
    for y_s in (0.0, y_d, -y_d):
        y_r, y_l = 0.5 * (y_s + y_d), 0.5 * (y_s - y_d)
        x0 = []
        for px, py in ((x_r, y_r), (x_l, y_l)):
            px, py = px / h, py / h  # G (sin, cos)
            amp = _amplitude_for(math.hypot(px, py), amp_max)
            bias = math.atan2(max(px, 0.0), py) if (px, py) != (0.0, 0.0) else ctx.gamma0
            x0 += [amp, bias]
        out.append(_feasible(x0, amp_max, s_min, s_max))
    half = amp_max / 2.0
    out.append(_feasible([half, ctx.gamma0, half, ctx.gamma0], amp_max, s_min, s_max))
    out.append(_feasible([half, 0.5 * math.pi, half, 0.5 * math.pi], amp_max, s_min, s_max))
    # one fin at full amplitude, the other still (where the fixed-bias optimum of far targets sits)
    for bias in (ctx.gamma0, 0.5 * math.pi, math.pi - ctx.gamma0):
        out.append(_feasible([amp_max, bias, 0.0, ctx.gamma0], amp_max, s_min, s_max))
        out.append(_feasible([0.0, ctx.gamma0, amp_max, bias], amp_max, s_min, s_max))
    fixed_start = None
    if fixed is not None:  # the fixed-bias solution, its forces reproduced at this |h|
        z = fixed.zeta_f
        h_fixed = (z * z - 1.0) / z
        if h_fixed * h > 0.0:
            ratio = abs(h_fixed / h)
            x0 = [_amplitude_for(ratio * fixed.gamma_AR * float(j1(fixed.gamma_AR)), amp_max), ctx.gamma0,
                  _amplitude_for(ratio * fixed.gamma_AL * float(j1(fixed.gamma_AL)), amp_max), ctx.gamma0]
            fixed_start = _feasible(x0, amp_max, s_min, s_max)
    return out, fixed_start
