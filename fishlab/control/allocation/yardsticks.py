"""The slow, careful yardstick of (39) the tests and ``benchmarks/allocation.py`` compare against."""

from __future__ import annotations

import math
import time

import numpy as np

from fishlab.control.allocation import kernels, tiebreak
from fishlab.control.allocation.fast import FastTables, defect_correction
from fishlab.control.allocation.problem import Allocation, check_target, check_weights, problem_context
from fishlab.control.allocation.settings import AllocationSettings
from fishlab.model import Scaling
from fishlab.params import RobotParams

__all__ = ["exhaustive_reference"]


def exhaustive_reference(v, robot: RobotParams, scaling: Scaling | None = None, gamma0=None, period=None,
                         weights=None, tie_break: bool = True) -> Allocation:  # fmt: skip
    """Slow, careful solution of (39): the yardstick for the solvers (tests, benchmark).

    1. A dense grid over ``(gamma_AR, gamma_AL, zeta_f)``, uniform in the amplitudes and in
       ``log zeta_f`` (sizes ``[reference]`` of ``data/allocation.toml``; a different grid from
       the fast solver's), evaluated with :func:`fishlab.fins.averaged_fin_forces_array` times K.
    2. The profile ``phi(zeta) = min over (gamma_AR^2, gamma_AL^2)`` at every zeta node: a 2-D
       bound-constrained damped Newton run to convergence from the node's best grid pair and,
       by continuation, from both neighbouring nodes' solutions.
    3. Each of the ``n_polish`` lowest local minima of the profile, and each of its
       ``n_polish`` lowest nodes, is refined with SciPy's
       bounded scalar minimiser (``minimize_scalar(method="bounded")``, ``xatol`` 1e-10 of the
       range) of ``phi`` over ``log zeta_f`` within one grid cell either side. The nesting is
       needed because the cost is badly scaled (``Q_w / Q_x ~ 900``, and the yaw input is ~60
       times the surge input): the valley of (39) is narrow and curved, and a 3-D local polish
       (L-BFGS-B, TNC, least squares) from a grid node often stops short of its floor, or at a
       spurious grid local minimum.
    4. The best point is polished in 3-D (damped Newton; with a scaling, defect correction with
       the true K; then SciPy's TNC with the true cost; each step kept only if it lowers the
       cost).

    For K = 1 the residuals are (11)-(13) in polynomial form (verified against
    ``averaged_fin_forces_array``); with a scaling, steps 2-4 use a bicubic interpolant of K on
    the reference's nodes and the final TNC polish and every returned cost use the true K. The
    returned point is never worse than the best grid node. Arguments as in :func:`allocate`.

    5. With ``tie_break`` (decision 8), the least ``gamma_AR^2 + gamma_AL^2`` among the points
       whose true cost is within the band ``(1 + rel_tol) J_min + abs_tol``: SciPy's SLSQP
       (minimise the amplitude subject to the band, on the true cost) from the minimiser, from
       the dense grid's points inside the band of least amplitude (one per run of zeta nodes)
       and from the profile's nodes inside it; a result outside the band is pulled back along
       the segment from its start. Independent of the fast solver's penalty path.
       ``Allocation.min_cost`` is ``J_min``.
    """
    from scipy.optimize import minimize, minimize_scalar

    t_start = time.perf_counter()
    v = check_target(v)
    settings = AllocationSettings.default()
    w = check_weights(weights, settings)
    ctx = problem_context(robot, scaling, robot.gamma0 if gamma0 is None else gamma0,
                          robot.period if period is None else period)  # fmt: skip
    key = ("reference", settings.ref_n_zeta, settings.ref_n_amplitude)
    tables = ctx.cache.get(key)
    if tables is None:
        amps = np.linspace(0.0, ctx.amp_max, settings.ref_n_amplitude)
        zs = np.exp(np.linspace(math.log(ctx.zeta_min), math.log(ctx.zeta_max), settings.ref_n_zeta))
        zs[0], zs[-1] = ctx.zeta_min, ctx.zeta_max
        right, left, _, _ = ctx.fin_tables(amps, zs)
        n_model = settings.ref_n_zeta if ctx.scaling is None else settings.ref_n_model_scaled
        model_tables = FastTables(ctx, n_model, n_model)
        tables = ctx.cache[key] = (amps, zs, right, left, model_tables)
    amps, zs, right, left, model_tables = tables
    a_max = ctx.amp_max**2
    work = kernels.make_work()
    model = model_tables.model(v, w)
    q = np.empty(3)
    lo2 = np.empty(3)
    hi2 = np.empty(3)
    lo = np.array([0.0, 0.0, ctx.zeta_min])
    hi = np.array([a_max, a_max, ctx.zeta_max])
    s_nodes = np.log(zs)
    s_tol = 1e-10 * (s_nodes[-1] - s_nodes[0])
    n_z = len(zs)
    phi, pa, pb, grid_best = np.empty(n_z), np.empty(n_z), np.empty(n_z), np.empty(4)
    grid = kernels.GridTables(right, left, amps**2, s_nodes)
    kernels.zeta_profile(model, grid, 200, work, phi, pa, pb, grid_best, True)

    def true_cost(p):
        u = ctx.inputs(math.sqrt(max(p[0], 0.0)), math.sqrt(max(p[1], 0.0)), p[2])[0]
        return float(np.dot(w, (u - v) ** 2))

    gi, gj, gk = (int(x) for x in grid_best[:3])
    best_p = np.array([amps[gj] ** 2, amps[gk] ** 2, zs[gi]])
    best_f = true_cost(best_p)
    is_min = np.ones(n_z, dtype=bool)
    is_min[1:] &= phi[1:] < phi[:-1]
    is_min[:-1] &= phi[:-1] <= phi[1:]
    cand = np.flatnonzero(is_min)
    cand = cand[np.argsort(phi[cand], kind="stable")][: settings.ref_n_polish]
    # and the lowest nodes: a basin's own minimum can hide next to a node of a lower basin
    lowest = np.argsort(phi, kind="stable")[: settings.ref_n_polish]
    for i in dict.fromkeys(cand.tolist() + lowest.tolist()):
        start = np.array([pa[i], pb[i]])
        seen = {"f": np.inf, "p": None}

        def profile(s_val, start=start, seen=seen):
            f = kernels.profile(s_val, start, model, 200, work, q, lo2, hi2)
            if f < seen["f"]:
                seen["f"], seen["p"] = f, q.copy()
            return f

        profile(s_nodes[i])
        minimize_scalar(profile, bounds=(s_nodes[max(i - 1, 0)], s_nodes[min(i + 1, n_z - 1)]),
                        method="bounded", options={"xatol": s_tol, "maxiter": 200})  # fmt: skip
        p = seen["p"].copy()
        kernels.polish(p, lo, hi, model, 200, work, 1e-15)
        f = true_cost(p)
        if f < best_f:
            best_p, best_f = p.copy(), f
    if not model_tables.exact:
        best_p = defect_correction(ctx, model_tables, best_p, v, w, settings, max_iter=200)
        best_f = true_cost(best_p)

    # final polish with SciPy's TNC on the true cost (normalised variables)
    def to_x(p):
        return np.array([p[0] / a_max, p[1] / a_max, (p[2] - ctx.zeta_min) / (ctx.zeta_max - ctx.zeta_min)])

    def to_p(x):
        x = np.clip(x, 0.0, 1.0)
        return np.array([x[0] * a_max, x[1] * a_max, ctx.zeta_min + x[2] * (ctx.zeta_max - ctx.zeta_min)])

    res = minimize(lambda x: true_cost(to_p(x)), to_x(best_p), method="TNC", bounds=[(0.0, 1.0)] * 3,
                   options={"ftol": 1e-16, "xtol": 1e-15, "gtol": 1e-14, "maxfun": 200})  # fmt: skip
    if true_cost(to_p(res.x)) < best_f:
        best_p = to_p(res.x)
    result = ctx.finish(math.sqrt(best_p[0]), math.sqrt(best_p[1]), best_p[2], v, w, "reference", t_start)
    if not (tie_break and tiebreak.enabled(settings)):
        return result
    best_p = np.array([result.gamma_AR**2, result.gamma_AL**2, result.zeta_f])
    j_tol = tiebreak.band(result.cost, settings)
    q = _reference_tie_break(ctx, model, true_cost, best_p, j_tol, amps, zs, right, left, v, w)
    if q is None or not q[0] + q[1] < best_p[0] + best_p[1]:
        return result
    return ctx.finish(math.sqrt(q[0]), math.sqrt(q[1]), q[2], v, w, "reference", t_start,
                      min_cost=result.cost)  # fmt: skip


_TIE_SAMPLES = 801  # zeta samples of the valley floor (uniform in log zeta)
_TIE_REFINED = 2  # feasible samples of least floor amplitude refined in zeta


def _reference_tie_break(ctx, model, true_cost, best_p, j_tol, amps, zs, right, left, v, w):
    """The least-amplitude point of the band (decision 8), independently of the fast solver's path.

    ``psi(zeta) = min gamma_AR^2 + gamma_AL^2`` subject to the true cost ``<= j_tol`` at that
    ``zeta`` (SciPy's SLSQP in 2-D from the valley floor, the minimiser of the cost over the
    amplitudes at that zeta); the floor is sampled on ``_TIE_SAMPLES`` zeta values (continued
    from the minimiser both ways and restarted from the dense grid's best pair at every sample),
    ``psi`` evaluated at the ``_TIE_REFINED`` feasible samples of least floor amplitude (per run
    of feasible samples) and minimised over ``log zeta`` between their neighbours by SciPy's
    bounded Brent search. The dense grid's own points inside the band are candidates too.
    """
    from scipy.optimize import minimize, minimize_scalar

    work = kernels.make_work()
    q3, lo3, hi3 = np.empty(3), np.empty(3), np.empty(3)
    a_max = ctx.amp_max**2
    s_all = np.linspace(math.log(ctx.zeta_min), math.log(ctx.zeta_max), _TIE_SAMPLES)
    s_star = math.log(best_p[2])
    k_star = int(np.argmin(np.abs(s_all - s_star)))
    s_all[k_star] = s_star
    floor = np.full((_TIE_SAMPLES, 3), np.nan)  # phi, a, b
    ref_s = np.log(zs)
    grid_cost = np.einsum("m,ijkm->ijk", w, (right[:, :, None, :] + left[:, None, :, :] - v) ** 2)
    node_best = [np.unravel_index(np.argmin(grid_cost[i]), grid_cost[i].shape) for i in range(len(zs))]

    def floor_at(n, warm):
        node = int(np.argmin(np.abs(ref_s - s_all[n])))
        j, k = node_best[node]
        out = None
        for start in (warm, np.array([amps[j] ** 2, amps[k] ** 2])):
            f = kernels.profile(s_all[n], start, model, 200, work, q3, lo3, hi3)
            if out is None or f < out[0]:
                out = (f, q3[0], q3[1])
        floor[n] = out

    floor_at(k_star, best_p[:2].copy())
    for rng in (range(k_star + 1, _TIE_SAMPLES), range(k_star - 1, -1, -1)):
        prev = k_star
        for n in rng:
            floor_at(n, floor[prev, 1:].copy())
            prev = n

    def psi(s_val, warm):
        """(amplitude, point) of the 2-D constrained minimum at zeta = exp(s_val); inf if infeasible."""
        z = min(max(math.exp(s_val), ctx.zeta_min), ctx.zeta_max)
        kernels.profile(s_val, warm, model, 200, work, q3, lo3, hi3)
        start = np.array([q3[0], q3[1], z])
        if not true_cost(start) <= j_tol:
            return math.inf, None

        def cost2(x):
            return true_cost(np.array([x[0] * a_max, x[1] * a_max, z]))

        band = {"type": "ineq", "fun": lambda x: (j_tol - cost2(x)) / max(j_tol, 1e-300)}
        res = minimize(lambda x: x[0] + x[1], start[:2] / a_max, jac=lambda x: np.array([1.0, 1.0]),
                       method="SLSQP", bounds=[(0.0, 1.0)] * 2, constraints=[band],
                       options={"ftol": 1e-12, "maxiter": 100})  # fmt: skip
        x = np.clip(res.x, 0.0, 1.0)
        x0 = start[:2] / a_max
        if not cost2(x) <= j_tol:  # pull back towards the feasible floor point
            lo_t, hi_t = 0.0, 1.0
            for _ in range(60):
                mid = 0.5 * (lo_t + hi_t)
                lo_t, hi_t = (mid, hi_t) if cost2(x0 + mid * (x - x0)) <= j_tol else (lo_t, mid)
            x = x0 + lo_t * (x - x0)
        p = np.array([x[0] * a_max, x[1] * a_max, z])
        return p[0] + p[1], p

    best, best_amp = best_p.copy(), best_p[0] + best_p[1]
    # the dense grid's points inside the band
    inside = np.argwhere(grid_cost <= j_tol)
    if inside.size:
        amp = amps[inside[:, 1]] ** 2 + amps[inside[:, 2]] ** 2
        i, j, k = inside[int(np.argmin(amp))]
        if amp.min() < best_amp:
            best, best_amp = np.array([amps[j] ** 2, amps[k] ** 2, zs[i]]), float(amp.min())
    feasible = floor[:, 0] <= j_tol
    chosen = []
    for run in _runs(feasible):
        chosen += list(run[np.argsort(floor[run, 1] + floor[run, 2], kind="stable")][:_TIE_REFINED])
    chosen = sorted(chosen, key=lambda n: floor[n, 1] + floor[n, 2])[:_TIE_REFINED]
    for n in chosen:
        warm = floor[n, 1:].copy()
        amp_n, p_n = psi(s_all[n], warm)
        if p_n is not None and amp_n < best_amp:
            best, best_amp = p_n, amp_n
        lo_s, hi_s = s_all[max(n - 1, 0)], s_all[min(n + 1, _TIE_SAMPLES - 1)]
        seen = {}

        def objective(s_val, warm=warm, seen=seen):
            amp_s, p_s = psi(s_val, warm)
            if p_s is not None and amp_s < seen.get("amp", math.inf):
                seen["amp"], seen["p"] = amp_s, p_s
            return amp_s if math.isfinite(amp_s) else 10.0

        minimize_scalar(objective, bounds=(lo_s, hi_s), method="bounded",
                        options={"xatol": 1e-9 * (s_all[-1] - s_all[0]), "maxiter": 60})  # fmt: skip
        if seen.get("amp", math.inf) < best_amp:
            best, best_amp = seen["p"], seen["amp"]
    return best


def _runs(mask) -> list[np.ndarray]:
    """Index arrays of the runs of consecutive True entries of a 1-D mask."""
    idx = np.flatnonzero(mask)
    return [run for run in np.split(idx, np.flatnonzero(np.diff(idx) > 1) + 1) if run.size]
