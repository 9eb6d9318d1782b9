"""The fast solver of (39) (``allocate(..., solver="fast")``, the default).

It exploits the structure of (11)-(13): for a fixed ``zeta_f`` every fin force is a quadratic
polynomial in ``a = gamma_A^2``, ``h(zeta) (c1 a + c2 a^2) + k(zeta) (d1 a + d2 a^2)`` with
``h = (zeta^2 - 1)/zeta`` and ``k = (1 + zeta)^2/zeta`` (the coefficients are read off
:func:`fishlab.fins.averaged_fin_forces_array` and verified against it), so the cost and its
exact Jacobian and Hessian are cheap closed forms (numba, :mod:`.kernels`). Steps:

1. A grid over ``(log zeta_f, gamma_AR^2, gamma_AL^2)`` from exact per-fin tables (the fins
   only share ``zeta_f``, so the 3-D grid costs two 2-D tables); for every zeta node its best
   amplitude pair. The node count is odd, so ``zeta_f = 1`` (no net thrust, ``h = 0``) is a
   node: a narrow basin of large-amplitude solutions lies next to it.
2. The profile ``phi(zeta) = min over (gamma_AR^2, gamma_AL^2)`` at every zeta node: a 2-D
   bound-constrained damped Newton (full Hessian) from the node's best pair and, by
   continuation, from both neighbouring nodes' solutions.
3. For the ``n_polish`` lowest local minima of the profile, the 1-D minimum of ``phi`` within
   one node either side: a root search on its slope (envelope theorem; Illinois regula falsi
   with bisection steps), golden section where the end slopes do not bracket a minimum.
4. A 3-D bound-constrained damped-Newton polish; the result, re-evaluated with the official
   functions, is never worse than the best grid node.

Why nested: the cost is badly scaled (``Q_w / Q_x ~ 900``, and the yaw input is ~60 times the
surge input), so the valley of (39) is narrow and curved in ``zeta_f``; a single 3-D local
polish crawls along it and stops short, while for a fixed ``zeta_f`` the valley is nearly
straight in the squared amplitudes. A non-constant scaling ``K`` enters the tables exactly at
the nodes. In the Newton steps the identified scaling of :mod:`fishlab.scaling`
(:class:`fishlab.scaling.IdentifiedScaling`, a polynomial of the fin's own amplitude and
``log zeta``) is evaluated in closed form (``kernels.K_POLY``), so the model is exact to
rounding; any other scaling enters through a bicubic interpolant of ``K`` on the same nodes,
followed by a few defect-correction rounds with the true ``K`` (:func:`defect_correction`). The
returned cost always uses the true ``K``.
"""

from __future__ import annotations

import functools
import math

import numpy as np

from fishlab.control.allocation import kernels, tiebreak
from fishlab.control.allocation.problem import Allocation, ProblemContext, structure_coefficients
from fishlab.control.allocation.settings import AllocationSettings
from fishlab.params import FinBeat
from fishlab.scaling import FEATURES, IdentifiedScaling

__all__ = ["FastTables", "fast_tables", "defect_correction", "solve_fast"]


def _pad(table: np.ndarray) -> np.ndarray:
    """Add one ghost node on each side of the first two axes (linear extrapolation)."""
    out = np.concatenate([2 * table[:1] - table[1:2], table, 2 * table[-1:] - table[-2:-1]], axis=0)
    return np.concatenate([2 * out[:, :1] - out[:, 1:2], out, 2 * out[:, -1:] - out[:, -2:-1]], axis=1)


class FastTables:
    """Grid and tables of the fast solver for one context and one pair of grid sizes."""

    def __init__(self, ctx: ProblemContext, n_zeta: int, n_amp: int):
        self.s_nodes = np.linspace(math.log(ctx.zeta_min), math.log(ctx.zeta_max), n_zeta)
        self.z_nodes = np.exp(self.s_nodes)
        self.z_nodes[0], self.z_nodes[-1] = ctx.zeta_min, ctx.zeta_max
        self.a_nodes = np.linspace(0.0, ctx.amp_max**2, n_amp)
        self.amp_nodes = np.sqrt(self.a_nodes)
        self.right, self.left, k_right, k_left = ctx.fin_tables(self.amp_nodes, self.z_nodes)
        self.right = np.ascontiguousarray(self.right)
        self.left = np.ascontiguousarray(self.left)
        self.coef = structure_coefficients(ctx)
        self.unit = k_right is None
        # K in closed form where the scaling is the identified polynomial (fishlab.scaling), else
        # interpolated on nodes uniform in (log zeta, gamma_A): a scaling smooth in gamma_A is not
        # smooth in gamma_A^2 at 0
        self.kpoly = np.ones((9, 3))
        self.k_right = np.ones((1, 1, 3))
        self.k_left = np.ones((1, 1, 3))
        amp_k = np.linspace(0.0, ctx.amp_max, n_amp)
        if self.unit:
            self.kmode = kernels.K_UNIT
        elif isinstance(ctx.scaling, IdentifiedScaling):
            self.kmode = kernels.K_POLY
            self.kpoly = _poly_coefficients(ctx.scaling)
        else:
            self.kmode = kernels.K_TABLE
            _, _, k_right, k_left = ctx.fin_tables(amp_k, self.z_nodes)
            self.k_right = np.ascontiguousarray(_pad(k_right))
            self.k_left = np.ascontiguousarray(_pad(k_left))
        #: the model is (11)-(13) times the true K up to rounding: no defect correction needed
        self.exact = self.kmode != kernels.K_TABLE
        self.grid = np.array(
            [self.s_nodes[0], self.s_nodes[1] - self.s_nodes[0], 0.0, amp_k[1],
             ctx.amp_max**2, ctx.zeta_min, ctx.zeta_max],
        )  # fmt: skip
        self.grid_tables = kernels.GridTables(self.right, self.left, self.a_nodes, self.s_nodes)

    def model(self, v, w) -> kernels.Model:
        """The kernels' :class:`~.kernels.Model` of target ``v`` and weights ``w`` on these tables."""
        return kernels.make_model(v, w, self.coef, self.kmode, self.k_right, self.k_left, self.kpoly,
                                  self.grid)  # fmt: skip


def _poly_coefficients(scaling: IdentifiedScaling) -> np.ndarray:
    """The ``kpoly`` array of :class:`~.kernels.Model` for an identified scaling.

    Verified against :meth:`IdentifiedScaling.factors` on a grid over its box; raises
    ``RuntimeError`` if the feature set of :mod:`fishlab.scaling` no longer is the one
    :func:`~.kernels.poly_k` evaluates.
    """
    if FEATURES != ("1", "x", "x^2", "s", "|s|", "x*s", "x*|s|", "s^2"):
        raise RuntimeError("allocation: fishlab.scaling.FEATURES changed; update kernels.poly_k")
    kpoly = np.zeros((9, 3))
    kpoly[:8] = np.array(scaling.coefficients, dtype=float).T
    kpoly[8, 0], kpoly[8, 1] = scaling.amplitude_max, math.log(scaling.zeta_max)
    kbuf = np.empty((6, 3))
    for gA in np.linspace(0.0, scaling.amplitude_max, 5):
        for z in np.geomspace(scaling.zeta_min, scaling.zeta_max, 7):
            kernels.poly_k(kpoly, math.log(z), float(gA), kbuf, 0)
            beat = FinBeat(scaling.gamma0, float(gA), scaling.period, float(z))
            if np.max(np.abs(kbuf[0] - np.array(scaling.factors(beat, "right")))) > 1e-12:
                raise RuntimeError("allocation: kernels.poly_k disagrees with IdentifiedScaling.factors")
    return kpoly


def fast_tables(ctx: ProblemContext, n_zeta: int, n_amp: int) -> FastTables:
    """The context's cached :class:`FastTables` of these grid sizes (built on first use)."""
    key = (n_zeta, n_amp)
    tables = ctx.cache.get(key)
    if tables is None:
        tables = ctx.cache[key] = FastTables(ctx, n_zeta, n_amp)
    return tables


def defect_correction(
    ctx: ProblemContext, tables: FastTables, p, v, w, settings: AllocationSettings, max_iter=None
):
    """Remove the K-interpolation error of the polish (non-constant scaling only).

    Defect correction: with ``d(p) = u_true(p) - u_model(p)`` (true K at ``p`` minus the
    interpolated model), re-polish the model problem for the shifted target ``v - d(p)``; a few
    rounds converge to the true problem's stationary point because ``d`` varies slowly. Each
    round is kept only if the true cost drops.
    """
    work = kernels.make_work()
    sq_w = np.sqrt(w)
    r_buf, j_buf = np.empty(3), np.empty((3, 3))
    lo = np.array([0.0, 0.0, ctx.zeta_min])
    hi = np.array([ctx.amp_max**2, ctx.amp_max**2, ctx.zeta_max])
    model = tables.model(v, w)

    def true_u(q):
        return ctx.inputs(math.sqrt(max(q[0], 0.0)), math.sqrt(max(q[1], 0.0)), q[2])[0]

    best = p.copy()
    u_best = true_u(best)
    f_best = float(np.dot(w, (u_best - v) ** 2))
    for _ in range(settings.fast_n_correction):
        kernels.residual(best, model, r_buf, j_buf, work)
        defect = u_best - (r_buf / sq_w + v)
        q = best.copy()
        shifted = model._replace(v=v - defect)
        kernels.polish(q, lo, hi, shifted, max_iter or settings.fast_max_iter, work, 1e-15)
        u_q = true_u(q)
        f_q = float(np.dot(w, (u_q - v) ** 2))
        if not f_q < f_best:
            break
        best, u_best, f_best = q, u_q, f_q
    return best


@functools.lru_cache(maxsize=8)
def fast_options(settings: AllocationSettings) -> kernels.FastOptions:
    """The ``[fast]`` settings the kernel :func:`~.kernels.fast_solve` reads (cached per settings)."""
    s = settings
    return kernels.FastOptions(s.fast_n_polish, s.fast_max_iter, s.fast_inner_iter, float(s.fast_zeta_tol),
                               s.fast_n_extra, s.fast_profile_iter)  # fmt: skip


def _repolish(ctx: ProblemContext, model, p, settings: AllocationSettings) -> np.ndarray:
    """Further rounds of the 3-D polish for the identified K in closed form, each kept only if the
    cost drops: the iteration budget the defect correction gives an interpolated K (its rounds
    re-polish), which the flat valley of an exactly producible target needs to reach its floor."""
    work = kernels.make_work()
    lo = np.array([0.0, 0.0, ctx.zeta_min])
    hi = np.array([ctx.amp_max**2, ctx.amp_max**2, ctx.zeta_max])
    f = kernels.cost(p, model, work)
    for _ in range(settings.fast_n_correction):
        q = p.copy()
        f_q = kernels.polish(q, lo, hi, model, settings.fast_max_iter, work, 1e-15)
        if not f_q < f:
            break
        p, f = q, f_q
    return p


def _same_point(a, b) -> bool:
    """Whether two points ``(a, b, zeta)`` coincide to 1e-6 relative (1e-9 absolute)."""
    return all(abs(float(a[i]) - float(b[i])) <= 1e-9 + 1e-6 * abs(float(b[i])) for i in range(3))


def solve_fast(ctx: ProblemContext, v, w, settings: AllocationSettings, t_start,
               tie_break: bool = True, trace: dict | None = None) -> Allocation:  # fmt: skip
    """The fast solution of (39) for target ``v`` and weights ``w`` (see the module docstring).

    With ``tie_break`` (and a non-empty band in ``settings``) the least-amplitude solution within
    the band of the least cost (decision 8, :mod:`.tiebreak`); otherwise the minimiser itself.

    ``trace``: a dict that, when given, receives the solver's decisions (the same computation,
    the same result): ``"grid_node"`` ``(i, j, k)`` and ``"grid_cost"`` of the best grid node,
    ``"profile"`` ``(phi, pa, pb)`` at the zeta nodes ``"z_nodes"``, ``"candidates"`` (rows
    ``(a, b, zeta, cost)`` of the polished basins, ``a = gamma_AR^2``, ``b = gamma_AL^2``),
    ``"minimiser"`` ``(a, b, zeta)`` and ``"j_min"`` its cost, ``"grid_won"`` (the grid node
    replaced the polished minimiser), and with the tie-break ``"band"`` (``J`` of the band's
    edge), ``"starts"`` (``(origin, point)``, origin ``"minimiser"``, ``"candidate"`` or
    ``"profile"``), ``"per_start"`` (:func:`.tiebreak.least_amplitude`'s record) and
    ``"returned"`` ``(a, b, zeta)`` before clipping (``None`` rows for the minimiser itself).
    """
    if ctx.scaling is None:
        key = (settings.fast_n_zeta, settings.fast_n_amplitude)
    else:  # denser nodes: the polish interpolates K between them
        key = (settings.fast_n_zeta_scaled, settings.fast_n_amplitude_scaled)
    tables = fast_tables(ctx, *key)
    n_z = len(tables.s_nodes)
    phi, pa, pb = np.empty(n_z), np.empty(n_z), np.empty(n_z)
    cands = np.empty((settings.fast_n_polish + settings.fast_n_extra, 4))
    model = tables.model(v, w)
    out = kernels.fast_solve(model, tables.grid_tables, fast_options(settings), phi, pa, pb, cands)
    p = out[:3].copy()
    if not tables.exact:
        p = defect_correction(ctx, tables, p, v, w, settings)
    elif not tables.unit:
        p = _repolish(ctx, model, p, settings)
    i, j, k = int(out[3]), int(out[4]), int(out[5])
    grid_cost = float(np.dot(w, (tables.right[i, j] + tables.left[i, k] - v) ** 2))
    if trace is not None:
        trace.update(grid_node=(i, j, k), grid_cost=grid_cost, profile=(phi.copy(), pa.copy(), pb.copy()),
                     z_nodes=tables.z_nodes.copy(), candidates=cands.copy(), minimiser=p.copy(),
                     grid_won=False, tie_break=bool(tie_break and tiebreak.enabled(settings)))  # fmt: skip
    if not (tie_break and tiebreak.enabled(settings)):
        result = ctx.finish(math.sqrt(max(p[0], 0.0)), math.sqrt(max(p[1], 0.0)), p[2], v, w, "fast", t_start)
        # never worse than the best grid node (evaluated exactly in the tables)
        if grid_cost < result.cost:
            result = ctx.finish(
                tables.amp_nodes[j], tables.amp_nodes[k], tables.z_nodes[i], v, w, "fast", t_start
            )
            if trace is not None:
                trace["grid_won"] = True
        if trace is not None:
            trace.update(j_min=result.cost, returned=np.array([result.gamma_AR**2, result.gamma_AL**2,
                                                               result.zeta_f]))  # fmt: skip
        return result
    # the tie-break: the least cost in the model when it is exact to rounding (K = 1, the
    # identified K), else with the official functions; the official cost of the returned beats
    # is computed once, at the end
    if tables.exact:
        work = kernels.make_work()
        box = ((0.0, ctx.amp_max**2), (0.0, ctx.amp_max**2), (ctx.zeta_min, ctx.zeta_max))
        p = np.array([min(max(float(x), lo), hi) for x, (lo, hi) in zip(p, box, strict=True)])  # np.clip
        j_min = kernels.cost(p, model, work)
    else:
        j_min = tiebreak.true_cost(ctx, p, v, w)
    grid_won = grid_cost < j_min
    if grid_won:  # never worse than the best grid node
        p, j_min = np.array([tables.a_nodes[j], tables.a_nodes[k], tables.z_nodes[i]]), grid_cost
    j_tol = tiebreak.band(j_min, settings)
    # the other basins' minima (polished candidates; with a scaling, defect-corrected) and the
    # profile's runs inside the band
    starts = [p]
    origins = ["minimiser"]
    for row in cands:
        if row[3] <= j_tol and not any(_same_point(row, q) for q in starts):
            starts.append(row[:3].copy() if tables.exact else defect_correction(ctx, tables, row[:3], v, w,
                                                                                   settings))  # fmt: skip
            origins.append("candidate")
    # runs of the profile inside the band that hold none of these starts
    for q in tiebreak.profile_starts(phi, pa, pb, tables.z_nodes, j_tol, settings.tie_n_starts,
                                     exclude=[s[2] for s in starts]):  # fmt: skip
        starts.append(q)
        origins.append("profile")
    per_start = [] if trace is not None else None
    q = tiebreak.least_amplitude(ctx, tables, starts, v, w, j_tol, settings, model=model, trace=per_start)
    if q is None or not q[0] + q[1] < p[0] + p[1]:
        q = p
    if trace is not None:
        trace.update(minimiser=p.copy(), j_min=j_min, grid_won=grid_won, band=j_tol,
                     starts=[(o, s.copy()) for o, s in zip(origins, starts, strict=True)],
                     per_start=per_start, returned=q.copy())  # fmt: skip
    return ctx.finish(math.sqrt(max(q[0], 0.0)), math.sqrt(max(q[1], 0.0)), q[2], v, w, "fast", t_start,
                      min_cost=j_min)  # fmt: skip
