"""General-purpose solvers of (39) for comparison: the paper's GA (pymoo) and SciPy's DE.

``"ga"``
    The paper's method: an elitist genetic algorithm, here pymoo's single-objective ``GA``
    (binary tournament, SBX crossover, polynomial mutation, ``(mu + lambda)`` fitness survival,
    duplicate elimination) over ``(gamma_AR, gamma_AL, zeta_f)`` with a fixed number of
    generations; population, generations, operators and default seed from ``[ga]``
    (50 individuals, 60 generations, seed 0 as shipped). With the tie-break (decision 8, the
    default) the GA's result is post-processed as the fast solver's is: its best individual is
    polished to the local minimum of (39) (the fast solver's 1-D search along zeta, damped
    Newton and defect correction), and from it and from the final population's members inside
    the band the least-amplitude solution is sought (:mod:`.tiebreak`).
``"scipy"``
    :func:`scipy.optimize.differential_evolution` with its L-BFGS-B polish (``[scipy]``), a
    general-purpose global optimizer for comparison.
"""

from __future__ import annotations

import math

import numpy as np

from fishlab.control.allocation import kernels, tiebreak
from fishlab.control.allocation.fast import defect_correction, fast_tables
from fishlab.control.allocation.problem import Allocation, ProblemContext
from fishlab.control.allocation.settings import AllocationSettings

__all__ = ["solve_ga", "solve_scipy"]


# --- GA (the paper's method) ----------------------------------------------------------------------
def solve_ga(ctx: ProblemContext, v, w, settings: AllocationSettings, seed: int, t_start,
             tie_break: bool = True) -> Allocation:  # fmt: skip
    """The paper's GA on (39) (see the module docstring); ``tie_break`` as in :func:`allocate`."""
    from pymoo.algorithms.soo.nonconvex.ga import GA
    from pymoo.config import Config
    from pymoo.core.problem import Problem
    from pymoo.operators.crossover.sbx import SBX
    from pymoo.operators.mutation.pm import PM
    from pymoo.optimize import minimize

    Config.warnings["not_compiled"] = False  # pymoo would print a note about its C extensions

    class _Problem39(Problem):
        def __init__(self):
            super().__init__(
                n_var=3, n_obj=1,
                xl=np.array([0.0, 0.0, ctx.zeta_min]), xu=np.array([ctx.amp_max, ctx.amp_max, ctx.zeta_max]),
            )  # fmt: skip

        def _evaluate(self, x, out, *args, **kwargs):
            u = ctx.inputs(x[:, 0], x[:, 1], x[:, 2])
            out["F"] = ((u - v) ** 2) @ w

    algorithm = GA(
        pop_size=settings.ga_population_size,
        crossover=SBX(prob=settings.ga_crossover_prob, eta=settings.ga_crossover_eta),
        mutation=PM(eta=settings.ga_mutation_eta),
        eliminate_duplicates=True,
    )
    res = minimize(_Problem39(), algorithm, ("n_gen", settings.ga_generations), seed=seed, verbose=False)
    x = np.atleast_2d(res.X)[0]
    if not (tie_break and tiebreak.enabled(settings)):
        return ctx.finish(x[0], x[1], x[2], v, w, "ga", t_start)
    return _ga_tie_break(ctx, v, w, settings, x, res.pop.get("X"), res.pop.get("F")[:, 0], t_start)


def _ga_tie_break(ctx: ProblemContext, v, w, settings: AllocationSettings, x_best, pop_x, pop_f, t_start):
    """Polish the GA's best individual to its local minimum, then the least-amplitude solution
    within the band from it and from the population (decision 8)."""
    if ctx.scaling is None:
        key = (settings.fast_n_zeta, settings.fast_n_amplitude)
    else:
        key = (settings.fast_n_zeta_scaled, settings.fast_n_amplitude_scaled)
    tables = fast_tables(ctx, *key)
    lo = np.array([0.0, 0.0, ctx.zeta_min])
    hi = np.array([ctx.amp_max**2, ctx.amp_max**2, ctx.zeta_max])
    best = ctx.finish(x_best[0], x_best[1], x_best[2], v, w, "ga", t_start)
    p = np.array([best.gamma_AR**2, best.gamma_AL**2, best.zeta_f])
    # the fast solver's local steps 3-4 from the GA's best: the 1-D minimum of the zeta profile
    # within one node of the fast grid either side, then the 3-D damped Newton
    model, work = tables.model(v, w), kernels.make_work()
    s, ds = math.log(p[2]), tables.s_nodes[1] - tables.s_nodes[0]
    s_tol = settings.fast_zeta_tol * (tables.s_nodes[-1] - tables.s_nodes[0])
    kernels.nested(p, max(s - ds, tables.s_nodes[0]), min(s + ds, tables.s_nodes[-1]), model,
                   settings.fast_inner_iter, s_tol, work, kernels.no_resume())  # fmt: skip
    kernels.polish(p, lo, hi, model, settings.fast_max_iter, work, 1e-15)
    if not tables.exact:
        p = defect_correction(ctx, tables, p, v, w, settings)
    polished = ctx.finish(math.sqrt(max(p[0], 0.0)), math.sqrt(max(p[1], 0.0)), p[2], v, w, "ga", t_start)
    if polished.cost < best.cost:
        best = polished
    j_tol = tiebreak.band(best.cost, settings)
    start = np.array([best.gamma_AR**2, best.gamma_AL**2, best.zeta_f])
    inside = np.flatnonzero(pop_f <= j_tol)
    members = sorted(inside, key=lambda n: pop_x[n, 0] ** 2 + pop_x[n, 1] ** 2)[: settings.tie_n_starts]
    starts = [start] + [np.array([pop_x[n, 0] ** 2, pop_x[n, 1] ** 2, pop_x[n, 2]]) for n in members]
    q = tiebreak.least_amplitude(ctx, tables, starts, v, w, j_tol, settings)
    if q is None or not q[0] + q[1] < start[0] + start[1]:
        q = start
    return ctx.finish(math.sqrt(max(q[0], 0.0)), math.sqrt(max(q[1], 0.0)), q[2], v, w, "ga", t_start,
                      min_cost=best.cost)  # fmt: skip


# --- SciPy differential evolution -----------------------------------------------------------
def solve_scipy(ctx: ProblemContext, v, w, settings: AllocationSettings, seed: int, t_start) -> Allocation:
    from scipy.optimize import differential_evolution

    def fun(x):
        x = np.asarray(x, dtype=float)
        u = ctx.inputs(x[0], x[1], x[2])
        f = ((u - v) ** 2) @ w
        return f if x.ndim == 2 else float(f[0])

    res = differential_evolution(
        fun,
        [(0.0, ctx.amp_max), (0.0, ctx.amp_max), (ctx.zeta_min, ctx.zeta_max)],
        popsize=settings.scipy_popsize, maxiter=settings.scipy_maxiter, tol=settings.scipy_tol,
        seed=seed, polish=True, vectorized=True, updating="deferred",
    )  # fmt: skip
    return ctx.finish(res.x[0], res.x[1], res.x[2], v, w, "scipy", t_start)
