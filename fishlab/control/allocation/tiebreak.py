"""The amplitude tie-break of (39) shared by the fast solver and the GA (decision 8).

With ``gamma_0`` fixed and one ``zeta_f`` for both fins, (39) has a one-dimensional valley of
nearly equal costs: eq. (11)-(13) are ``(zeta^2 - 1)/zeta`` (plus a small ``m_p`` term in ``k``)
times a polynomial in ``gamma_A``, so the same averaged forces come from a large, nearly
symmetric beat or from a small, strongly asymmetric one, and the cost along that valley changes
only through the small ``gamma_A`` dependence of the ratio ``f_y / f_x``. The allocators
therefore solve (39) lexicographically: first the least cost ``J_min``, then, among the
solutions with

    J <= (1 + rel_tol) J_min + abs_tol        ([tie_break] of data/allocation.toml),

the one of least ``gamma_AR^2 + gamma_AL^2`` (:func:`band`, :func:`least_amplitude`). The band
is found in the solver's own model (K interpolated for a non-constant scaling, with the same
defect correction as the minimisation) and every accepted point is checked with the true K.
"""

from __future__ import annotations

import math

import numpy as np

from fishlab.control.allocation import kernels
from fishlab.control.allocation.problem import ProblemContext
from fishlab.control.allocation.settings import AllocationSettings

__all__ = ["band", "enabled", "profile_starts", "true_cost", "least_amplitude"]


def enabled(settings: AllocationSettings) -> bool:
    """Whether the settings ask for a tie-break (a band wider than the minimum itself)."""
    return settings.tie_rel_tol > 0.0 or settings.tie_abs_tol > 0.0


def band(j_min: float, settings: AllocationSettings) -> float:
    """Largest cost (39) that counts as optimal: ``(1 + rel_tol) J_min + abs_tol``."""
    return (1.0 + settings.tie_rel_tol) * j_min + settings.tie_abs_tol


def profile_starts(phi, pa, pb, z_nodes, j_tol: float, n_starts: int, exclude=()) -> list[np.ndarray]:
    """Starts of the tie-break in other parts of the band: per run of consecutive zeta nodes whose
    profile cost is inside the band, the node of least amplitude; the ``n_starts`` of least
    amplitude, as points ``(gamma_AR^2, gamma_AL^2, zeta_f)``. A run that spans (between its
    neighbouring nodes) one of the zeta values ``exclude`` (starts already taken) is skipped."""
    inside = np.asarray(phi) <= j_tol
    if n_starts <= 0 or not inside.any():
        return []
    amp = np.asarray(pa) + np.asarray(pb)
    reps = []
    i, n = 0, len(inside)
    while i < n:
        if not inside[i]:
            i += 1
            continue
        j = i
        while j + 1 < n and inside[j + 1]:
            j += 1
        k = i + int(np.argmin(amp[i : j + 1]))
        z_lo, z_hi = z_nodes[max(i - 1, 0)], z_nodes[min(j + 1, n - 1)]
        if not any(z_lo <= z <= z_hi for z in exclude):
            reps.append((amp[k], k))
        i = j + 1
    reps.sort()
    return [np.array([pa[k], pb[k], z_nodes[k]]) for _, k in reps[:n_starts]]


def true_cost(ctx: ProblemContext, p, v, w) -> float:
    """Cost (39) of ``p = (gamma_AR^2, gamma_AL^2, zeta_f)`` with the official (11)-(13) times the true K."""
    u = ctx.inputs(math.sqrt(max(p[0], 0.0)), math.sqrt(max(p[1], 0.0)), p[2])[0]
    return float(np.dot(w, (u - v) ** 2))


def least_amplitude(ctx: ProblemContext, tables, starts, v, w, j_tol: float, settings: AllocationSettings,
                    model=None, trace: list | None = None) -> np.ndarray | None:  # fmt: skip
    """The point of least ``gamma_AR^2 + gamma_AL^2`` with true cost ``<= j_tol`` reached from ``starts``.

    Parameters
    ----------
    ctx : ProblemContext
    tables : fishlab.control.allocation.fast.FastTables
        The model the searches run in, and its zeta nodes.
    starts : list of ndarray (3,)
        Points ``(gamma_AR^2, gamma_AL^2, zeta_f)``, the minimiser first; those with true cost
        above ``j_tol`` are skipped.
    v, w : ndarray (3,)
        Target and weights of (39).
    j_tol : float
        The band, :func:`band` of the least cost.
    model : fishlab.control.allocation.kernels.Model or None
        ``tables.model(v, w)`` if the caller has it.
    trace : list or None
        When given, one dict per start is appended (the same computation): ``start``,
        ``start_cost``, and for a start inside the band the refined ``point`` and its ``cost``
        (``None`` for a start outside the band).

    Returns
    -------
    ndarray (3,) or None
        The best feasible point found, None if no start is feasible. From each start the valley
        floor is walked along zeta in the start's basin up to the level ``J_start + floor_level
        (j_tol - J_start)`` (:func:`fishlab.control.allocation.kernels.floor_walk`: a local
        method in 3-D cannot travel far along the thin, curved valley), and the floor point of
        least amplitude is refined in 3-D to the band's edge
        (:func:`fishlab.control.allocation.kernels.kkt_refine`). With a non-constant scaling the
        model's target is shifted by the defect ``u_true - u_model`` at the start (as in
        :func:`fishlab.control.allocation.fast.defect_correction`); a result the true K puts
        outside the band is returned to it and refined again with the defect at that result,
        ``[fast] n_correction`` times at most, and dropped if it stays outside.
    """
    work = kernels.make_work()
    lo = np.array([0.0, 0.0, ctx.zeta_min])
    hi = np.array([ctx.amp_max**2, ctx.amp_max**2, ctx.zeta_max])
    model = tables.model(v, w) if model is None else model
    sq_w = np.sqrt(w)
    r_buf, j_buf = np.empty(3), np.empty((3, 3))
    s_tol = settings.fast_zeta_tol * (tables.s_nodes[-1] - tables.s_nodes[0])
    if tables.exact:  # the kernels' polynomial form of (11)-(13), equal to them to rounding
        def cost_of(p):
            return kernels.cost(p, model, work)
    else:
        def cost_of(p):
            return true_cost(ctx, p, v, w)

    def shifted_at(p):
        if tables.exact:
            return model
        kernels.residual(p, model, r_buf, j_buf, work)
        u_true = ctx.inputs(math.sqrt(max(p[0], 0.0)), math.sqrt(max(p[1], 0.0)), p[2])[0]
        return model._replace(v=v - (u_true - (r_buf / sq_w + v)))

    best, best_amp = None, math.inf
    for start in starts:
        start = np.array(start, dtype=float)
        f_start = cost_of(start)
        if trace is not None:
            trace.append({"start": start.copy(), "start_cost": f_start, "point": None, "cost": None})
        if not f_start <= j_tol:
            continue
        if start[0] + start[1] < best_amp:
            best, best_amp = start.copy(), start[0] + start[1]
        level = f_start + settings.tie_floor_level * (j_tol - f_start)
        # the model aims just inside the band: 1e-12 of it for rounding (the official (11)-(13) and
        # the polynomial form differ by ~1e-15), and with an interpolated K a millionth of the band
        # more, so that the defect corrections below end inside the true band rather than converge
        # onto its edge
        j_model = j_tol * (1.0 - 1e-12) - (0.0 if tables.exact else 1e-6 * (j_tol - f_start))
        model_n = shifted_at(start)
        q = kernels.floor_walk(model_n, tables.s_nodes, start, level, settings.fast_inner_iter, s_tol)
        kernels.kkt_refine(q, lo, hi, model_n, j_model, settings.tie_max_iter, work)
        for _ in range(0 if tables.exact else settings.fast_n_correction):
            if cost_of(q) <= j_tol:
                break
            # the model made exact at q (defect shift there): back into the band and refined again
            kernels.kkt_refine(q, lo, hi, shifted_at(q), j_model, settings.tie_max_iter, work)
        if trace is not None:
            trace[-1].update(point=q.copy(), cost=cost_of(q))
        if cost_of(q) <= j_tol and q[0] + q[1] < best_amp:
            best, best_amp = q.copy(), q[0] + q[1]
    return best
