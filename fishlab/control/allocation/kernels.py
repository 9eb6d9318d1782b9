"""Numba kernels of the fast allocation (39) and of its exhaustive reference.

Every kernel takes the problem as one packed :class:`Model` (target, weights, structure
coefficients, K interpolant, bounds) and its scratch memory as one :class:`Work`, built once per
solve by :func:`make_model` / :func:`make_work`, instead of a dozen positional buffers. Both are
named tuples of arrays (numba passes them as typed tuples; field access costs nothing).

Variables are ``p = (a, b, zeta)`` with ``a = gamma_AR^2`` and ``b = gamma_AL^2``: for a fixed
``zeta`` the fin inputs are quadratic in ``a`` and ``b`` (see
:func:`fishlab.control.allocation.problem.structure_coefficients`).

Speed (every closed-loop step solves (39) once; ``benchmarks/trial.py``): the kernels that
allocate nothing are compiled without numba's reference counting (``_nrt=False``: an array
argument otherwise costs two atomic operations per call, more than the arithmetic of a
residual; allocating in one of them fails at compile time), the innermost ones are inlined
(``inline="always"``, the finite-difference Hessian too: a call passing a dozen arrays costs
as much as its arithmetic), the quantities of one zeta are cached in ``Work.zc`` (:func:`_zeta_terms`,
emptied at each entry point) and a finite-difference step in one fin's amplitude recomputes
that fin only. The grid scan skips the rows that provably cannot hold a better pair (a lower bound
from the yaw term, :func:`_grid_scan`), the profile's slope reads the Jacobian the polish leaves,
and the 1-D search resumes the zeta profile's runs it would repeat from their start
(:func:`_save_run`, :func:`nested`: every iteration of a shorter run is one of the longer run's).
All of these leave the floating-point operations and their order unchanged for every value that
enters a result.

Every kernel releases the GIL (``nogil=True``, as do the plant's and the observer's): on a dask
worker the trial runs in a thread beside the worker's event loop and its profiler, which wake
every few milliseconds; a kernel that held the GIL made each wake-up wait for it and the trial
for the wake-up (a thread waking every 5 ms slowed a trial by ~25 % with the GIL held, ~4 %
with it released).
"""

from __future__ import annotations

import math
from collections import namedtuple

import numba
import numpy as np

#: The problem (39) as the kernels see it.
#:
#: ``v`` target (3,); ``w`` weights ``(Q_x, Q_y, Q_w)``; ``sq_w = sqrt(w)``; ``coef`` the
#: structure coefficients (3, 2, 2); ``kmode`` how K enters: :data:`K_UNIT` (K = 1),
#: :data:`K_TABLE` (``k_right``, ``k_left``: padded K tables on nodes uniform in ``(log zeta,
#: gamma_A)``, a bicubic interpolant) or :data:`K_POLY` (``kpoly``: K in closed form, the
#: polynomial of :data:`fishlab.scaling.FEATURES`, the same for both fins; rows 0-7 the
#: coefficients of the features for the components ``(K_fx, K_fy, K_m)`` in the columns, row 8
#: ``(gamma_A,max, ln zeta_max, 0)`` of the features' normalisation); unused arrays are ones
#: (1, 1, 3) / (9, 3); ``grid`` = ``(log zeta_0, d log zeta, gamma_A,0, d gamma_A, gamma_A,max^2,
#: zeta_min, zeta_max)``: the K-interpolation grid and the box.
Model = namedtuple("Model", ["v", "w", "sq_w", "coef", "kmode", "k_right", "k_left", "kpoly", "grid"])

#: ``Model.kmode``: K = 1, K interpolated on tables, K a polynomial of the features.
K_UNIT, K_TABLE, K_POLY = 0, 1, 2

#: Scratch memory of the kernels: ``kbuf`` (6, 3) K and its derivatives of both fins, ``wbuf``
#: (4, 4) interpolation weights, ``ws`` (35, 3) vectors and 3x3 matrices of the Newton steps
#: (rows 0-26 :func:`polish`, 27-31 the 1-D searches, 32-34 the state a :func:`polish` ends or
#: resumes with, :data:`_CK_LEN`), ``ws_a`` (3, 4) the elimination matrix,
#: ``zc`` (2, :data:`_ZC_SIZE`) the quantities of one zeta (:func:`_zeta_terms`; row 0 at the
#: current point, row 1 at the zeta of a finite-difference step).
Work = namedtuple("Work", ["kbuf", "wbuf", "ws", "ws_a", "zc"])

#: Length of a :func:`_zeta_terms` row: ``(zeta, h, dh, k, dk, log zeta, g, |g|, sign g)`` and, for
#: :data:`K_POLY`, seven products of the coefficients with the zeta-only features per component.
_ZC_SIZE = 9 + 7 * 3

#: Length of a record of a :func:`polish` run (:func:`_save_run`): its start ``(a, b)``, its end
#: ``(a, b)``, cost, damping, iterations done, last decrease (NaN: it ended as every longer run
#: would, the cost 0 or no step accepted), residuals (3) and Jacobian (9) at the end; index 20 of a
#: resume record (:func:`nested`) says whether it is used.
_CK_LEN = 20

#: Options of :func:`fast_solve` (see ``[fast]`` of ``data/allocation.toml``).
FastOptions = namedtuple(
    "FastOptions", ["n_polish", "max_iter", "inner_iter", "zeta_tol", "n_extra", "profile_iter"]
)

#: The solver's grid: exact per-fin input tables ``right``, ``left`` (n_zeta, n_amp, 3) on the
#: nodes ``a_nodes`` (squared amplitudes) and ``s_nodes`` (log zeta).
GridTables = namedtuple("GridTables", ["right", "left", "a_nodes", "s_nodes"])


def make_model(v, w, coef, kmode, k_right, k_left, kpoly, grid) -> Model:
    """Pack the problem for the kernels (``v`` and ``w`` as float arrays, ``sq_w = sqrt(w)``)."""
    v = np.ascontiguousarray(v, dtype=float)
    w = np.ascontiguousarray(w, dtype=float)
    return Model(v, w, np.sqrt(w), coef, int(kmode), k_right, k_left, kpoly, grid)


def no_resume() -> np.ndarray:
    """The ``resume`` argument of :func:`nested` that resumes no run."""
    return np.zeros((2, _CK_LEN + 1))


def make_work() -> Work:
    """Fresh scratch memory for the kernels."""
    return Work(np.ones((6, 3)), np.empty((4, 4)), np.zeros((35, 3)), np.empty((3, 4)),
                np.full((2, _ZC_SIZE), np.nan))  # fmt: skip


@numba.njit(cache=True, nogil=True)
def _new_work():
    """:func:`make_work` inside the kernels (the zeta cache empty: NaN never equals a zeta)."""
    return Work(np.ones((6, 3)), np.empty((4, 4)), np.zeros((35, 3)), np.empty((3, 4)),
                np.full((2, _ZC_SIZE), np.nan))  # fmt: skip


@numba.njit(cache=True, _nrt=False, inline="always")
def _forget_zeta(zc):
    """Empty the zeta cache (at each entry point: the model may differ from the last call's)."""
    zc[0, 0] = np.nan
    zc[1, 0] = np.nan


@numba.njit(cache=True, _nrt=False, inline="always")
def _zeta_terms(z, kmode, kpoly, zc, row):
    """The quantities of :func:`_residual` that depend on zeta alone, into ``zc[row]`` unless it
    holds them for this ``z`` already: ``h = (z^2 - 1)/z``, ``dh``, ``k = (1 + z)^2/z``, ``dk``,
    ``s = log z`` (not for :data:`K_UNIT`) and, for :data:`K_POLY`, ``g = s / ln zeta_max``,
    ``|g|``, ``sign g`` and the products of the coefficients with them that :func:`poly_k` forms.
    The same operations in the same order as there: the values are bitwise the same."""
    c = zc[row]
    if c[0] == z:
        return
    c[0] = z
    c[1] = (z * z - 1.0) / z
    c[2] = 1.0 + 1.0 / (z * z)
    c[3] = (1.0 + z) ** 2 / z
    c[4] = 1.0 - 1.0 / (z * z)
    if kmode == K_UNIT:
        return
    s = math.log(z)
    c[5] = s
    if kmode != K_POLY:
        return
    g = s / kpoly[8, 1]
    ag = abs(g)
    sg = 1.0 if g > 0.0 else (-1.0 if g < 0.0 else 0.0)
    c[6], c[7], c[8] = g, ag, sg
    for m in range(3):
        c3, c4, c5, c6, c7 = kpoly[3, m], kpoly[4, m], kpoly[5, m], kpoly[6, m], kpoly[7, m]
        base = 9 + 7 * m
        c[base] = c3 * g
        c[base + 1] = c4 * ag
        c[base + 2] = c7 * g * g
        c[base + 3] = c3 + c4 * sg
        c[base + 4] = 2.0 * c7 * g
        c[base + 5] = c5 * g
        c[base + 6] = c6 * ag


@numba.njit(cache=True, _nrt=False, inline="always")
def _poly_k_at(kpoly, c, amp, kbuf, row, with_s):
    """:func:`poly_k` with the zeta-only terms read from a :func:`_zeta_terms` row ``c`` (bitwise
    the same values); dK/d(log zeta) (``kbuf[row + 1]``) only ``with_s``."""
    a_max, l_max = kpoly[8, 0], kpoly[8, 1]
    x = min(amp, a_max) / a_max
    dx = 1.0 / a_max if amp < a_max else 0.0
    g, ag, sg = c[6], c[7], c[8]
    for m in range(3):
        c0, c1, c2, c5, c6 = kpoly[0, m], kpoly[1, m], kpoly[2, m], kpoly[5, m], kpoly[6, m]
        base = 9 + 7 * m
        kbuf[row, m] = (c0 + c1 * x + c2 * x * x + c[base] + c[base + 1] + c5 * x * g + c6 * x * ag
                        + c[base + 2])  # fmt: skip
        if with_s:
            kbuf[row + 1, m] = (c[base + 3] + c5 * x + c6 * x * sg + c[base + 4]) / l_max
        kbuf[row + 2, m] = (c1 + 2.0 * c2 * x + c[base + 5] + c[base + 6]) * dx


@numba.njit(cache=True, _nrt=False, inline="always")
def _cubic_weights(t, wbuf, row):
    """Catmull-Rom weights of nodes -1, 0, 1, 2 at ``0 <= t <= 1`` into ``wbuf[row]``, their
    t-derivatives into ``wbuf[row + 1]``."""
    t2 = t * t
    t3 = t2 * t
    wbuf[row, 0] = 0.5 * (-t3 + 2.0 * t2 - t)
    wbuf[row, 1] = 0.5 * (3.0 * t3 - 5.0 * t2 + 2.0)
    wbuf[row, 2] = 0.5 * (-3.0 * t3 + 4.0 * t2 + t)
    wbuf[row, 3] = 0.5 * (t3 - t2)
    wbuf[row + 1, 0] = 0.5 * (-3.0 * t2 + 4.0 * t - 1.0)
    wbuf[row + 1, 1] = 0.5 * (9.0 * t2 - 10.0 * t)
    wbuf[row + 1, 2] = 0.5 * (-9.0 * t2 + 8.0 * t + 1.0)
    wbuf[row + 1, 3] = 0.5 * (3.0 * t2 - 2.0 * t)


@numba.njit(cache=True, nogil=True, _nrt=False)
def _interp_k(table, s, a, grid, kbuf, row, wbuf):
    """Bicubic (Catmull-Rom) interpolant of a padded K table at ``(log zeta, gamma_A = a)``.

    Writes K to ``kbuf[row]``, dK/d(log zeta) to ``kbuf[row + 1]``, dK/d(gamma_A) to
    ``kbuf[row + 2]``.
    """
    n_s = table.shape[0] - 2
    n_a = table.shape[1] - 2
    xs = (s - grid[0]) / grid[1]
    xa = (a - grid[2]) / grid[3]
    i = min(max(math.floor(xs), 0), n_s - 2)
    j = min(max(math.floor(xa), 0), n_a - 2)
    _cubic_weights(xs - i, wbuf, 0)
    _cubic_weights(xa - j, wbuf, 2)
    for m in range(3):
        kbuf[row, m] = 0.0
        kbuf[row + 1, m] = 0.0
        kbuf[row + 2, m] = 0.0
    for p in range(4):
        for q in range(4):
            for m in range(3):
                val = table[i + p, j + q, m]
                kbuf[row, m] += wbuf[0, p] * wbuf[2, q] * val
                kbuf[row + 1, m] += wbuf[1, p] * wbuf[2, q] * val
                kbuf[row + 2, m] += wbuf[0, p] * wbuf[3, q] * val
    for m in range(3):
        kbuf[row + 1, m] /= grid[1]
        kbuf[row + 2, m] /= grid[3]


@numba.njit(cache=True, nogil=True, _nrt=False)
def poly_k(kpoly, s, amp, kbuf, row):
    """K in closed form (:data:`K_POLY`) at ``(log zeta = s, gamma_A = amp)``: K to ``kbuf[row]``,
    dK/d(log zeta) to ``kbuf[row + 1]``, dK/d(gamma_A) to ``kbuf[row + 2]`` (as :func:`_interp_k`).

    Features ``(1, x, x^2, sigma, |sigma|, x sigma, x |sigma|, sigma^2)`` with ``x = gamma_A /
    gamma_A,max`` (at most 1, as :meth:`fishlab.scaling.IdentifiedScaling.factors` clips it) and
    ``sigma = ln zeta / ln zeta_max``; ``d|sigma|/dsigma = sign(sigma)`` (0 at zeta = 1).
    """
    a_max, l_max = kpoly[8, 0], kpoly[8, 1]
    x = min(amp, a_max) / a_max
    dx = 1.0 / a_max if amp < a_max else 0.0
    g = s / l_max
    ag = abs(g)
    sg = 1.0 if g > 0.0 else (-1.0 if g < 0.0 else 0.0)
    for m in range(3):
        c0, c1, c2, c3, c4, c5, c6, c7 = (kpoly[0, m], kpoly[1, m], kpoly[2, m], kpoly[3, m], kpoly[4, m],
                                          kpoly[5, m], kpoly[6, m], kpoly[7, m])  # fmt: skip
        kbuf[row, m] = c0 + c1 * x + c2 * x * x + c3 * g + c4 * ag + c5 * x * g + c6 * x * ag + c7 * g * g
        kbuf[row + 1, m] = (c3 + c4 * sg + c5 * x + c6 * x * sg + 2.0 * c7 * g) / l_max
        kbuf[row + 2, m] = (c1 + 2.0 * c2 * x + c5 * g + c6 * ag) * dx


@numba.njit(cache=True, nogil=True, _nrt=False)
def residual(p, model, r, jac, work):
    """Weighted residuals ``r = sqrt(Q) (u - v)``, their Jacobian w.r.t. ``p = (a, b, zeta)``
    (``a = gamma_AR^2``, ``b = gamma_AL^2``) and the cost ``r . r`` (eq. 39)."""
    _forget_zeta(work.zc)
    return _residual(p, model.v, model.sq_w, model.coef, model.kmode, model.k_right, model.k_left,
                     model.kpoly, model.grid, r, jac, work.kbuf, work.wbuf, work.zc)  # fmt: skip


@numba.njit(cache=True, _nrt=False, inline="always")
def _fin_k(kmode, table, kpoly, grid, c, amp, kbuf, row, wbuf, with_s=True):
    """One fin's K, dK/d(log zeta) and dK/da (``a = gamma_A^2``) into ``kbuf[row:row + 3]`` at the
    zeta of the :func:`_zeta_terms` row ``c`` and ``gamma_A = amp``: the chain rule ``dK/da =
    dK/dgamma_A / (2 gamma_A)``; the force is O(a), so force * dK/da -> 0 as a -> 0. Without
    ``with_s`` the closed form leaves dK/d(log zeta) out."""
    if kmode == K_TABLE:
        _interp_k(table, c[5], amp, grid, kbuf, row, wbuf)
    else:
        _poly_k_at(kpoly, c, amp, kbuf, row, with_s)
    for m in range(3):
        kbuf[row + 2, m] = kbuf[row + 2, m] / (2.0 * amp) if amp > 1e-150 else 0.0


@numba.njit(cache=True, nogil=True, _nrt=False)
def _residual(p, v, sq_w, coef, kmode, k_right, k_left, kpoly, grid, r, jac, kbuf, wbuf, zc):
    """:func:`residual` on the unpacked fields, the zeta-only quantities from the cache ``zc`` (row 0,
    :func:`_zeta_terms`). The hot loops (:func:`polish`, :func:`_second_order_fd`) inline
    :func:`_residual_z` instead; a call with a dozen arrays costs as much as the arithmetic."""
    return _residual_z(p, v, sq_w, coef, kmode, k_right, k_left, kpoly, grid, r, jac, kbuf, wbuf, zc, 0)


@numba.njit(cache=True, _nrt=False, inline="always")
def _residual_z(p, v, sq_w, coef, kmode, k_right, k_left, kpoly, grid, r, jac, kbuf, wbuf, zc, row):
    """:func:`_residual` with the zeta-only quantities in row ``row`` of the cache ``zc``."""
    a, b, z = p[0], p[1], p[2]
    _zeta_terms(z, kmode, kpoly, zc, row)
    c = zc[row]
    h, dh, k, dk = c[1], c[2], c[3], c[4]
    if kmode != K_UNIT:
        _fin_k(kmode, k_right, kpoly, grid, c, math.sqrt(max(a, 0.0)), kbuf, 0, wbuf)
        _fin_k(kmode, k_left, kpoly, grid, c, math.sqrt(max(b, 0.0)), kbuf, 3, wbuf)
    f = 0.0
    for m in range(3):
        sign = 1.0 if m == 0 else -1.0
        c1h, c2h, c1k, c2k = coef[m, 0, 0], coef[m, 0, 1], coef[m, 1, 0], coef[m, 1, 1]
        ph = c1h * a + c2h * a * a
        pk = c1k * a + c2k * a * a
        fr = h * ph + k * pk
        fr_a = h * (c1h + 2.0 * c2h * a) + k * (c1k + 2.0 * c2k * a)
        fr_z = dh * ph + dk * pk
        qh = c1h * b + c2h * b * b
        qk = c1k * b + c2k * b * b
        fl = sign * (h * qh + k * qk)
        fl_b = sign * (h * (c1h + 2.0 * c2h * b) + k * (c1k + 2.0 * c2k * b))
        fl_z = sign * (dh * qh + dk * qk)
        if kmode == K_UNIT:
            u = fr + fl
            j0, j1, j2 = fr_a, fl_b, fr_z + fl_z
        else:
            kr, kr_s, kr_a = kbuf[0, m], kbuf[1, m], kbuf[2, m]
            kl, kl_s, kl_a = kbuf[3, m], kbuf[4, m], kbuf[5, m]
            u = fr * kr + fl * kl
            j0 = fr_a * kr + fr * kr_a
            j1 = fl_b * kl + fl * kl_a
            j2 = fr_z * kr + fr * kr_s / z + fl_z * kl + fl * kl_s / z
        r[m] = sq_w[m] * (u - v[m])
        jac[m, 0] = sq_w[m] * j0
        jac[m, 1] = sq_w[m] * j1
        jac[m, 2] = sq_w[m] * j2
        f += r[m] * r[m]
    return f


@numba.njit(cache=True, nogil=True, _nrt=False)
def _solve_small(mat, rhs, free, out, A):
    """Solve ``mat x = rhs`` on the free variables (``x = 0`` on the others) by Gaussian
    elimination with partial pivoting; ``A`` is a (3, 4) scratch array. False if singular."""
    n_free = 0
    for r in range(3):
        for c in range(3):
            A[r, c] = mat[r, c] if (free[r] and free[c]) else (1.0 if r == c else 0.0)
        A[r, 3] = rhs[r] if free[r] else 0.0
        n_free += 1 if free[r] else 0
    if n_free == 0:
        return False
    for c in range(3):
        piv = c
        for r in range(c + 1, 3):
            if abs(A[r, c]) > abs(A[piv, c]):
                piv = r
        if A[piv, c] == 0.0:
            return False
        if piv != c:
            for q in range(4):
                A[c, q], A[piv, q] = A[piv, q], A[c, q]
        for r in range(c + 1, 3):
            fac = A[r, c] / A[c, c]
            for q in range(c, 4):
                A[r, q] -= fac * A[c, q]
    for r in range(2, -1, -1):
        acc = A[r, 3]
        for q in range(r + 1, 3):
            acc -= A[r, q] * out[q]
        out[r] = acc / A[r, r]
    return True


@numba.njit(cache=True, _nrt=False, inline="always")
def _solve_first_two(mat, rhs, out):
    """:func:`_solve_small` with free variables 0 and 1 only (zeta pinned): the same elimination
    with partial pivoting and the same back substitution, without the operations on the pinned
    row and column (they add or subtract zeros), so the same numbers up to the sign of a zero."""
    return _solve_two(mat[0, 0], mat[0, 1], mat[1, 0], mat[1, 1], rhs[0], rhs[1], out)


@numba.njit(cache=True, _nrt=False, inline="always")
def _solve_two(a00, a01, a10, a11, a03, a13, out):
    """:func:`_solve_first_two` of the matrix ``((a00, a01), (a10, a11))`` and right-hand side
    ``(a03, a13)`` given as scalars."""
    if abs(a10) > abs(a00):
        a00, a01, a03, a10, a11, a13 = a10, a11, a13, a00, a01, a03
    if a00 == 0.0:
        return False
    fac = a10 / a00
    a11 -= fac * a01
    a13 -= fac * a03
    if a11 == 0.0:
        return False
    out[2] = 0.0
    out[1] = a13 / a11
    out[0] = (a03 - a01 * out[1]) / a00
    return True


@numba.njit(cache=True, nogil=True, _nrt=False)
def _second_order_unit(p, r, sq_w, coef, free, H):
    """Add ``sum_m r_m d^2 r_m / dp_i dp_j`` (K = 1, analytic) to ``H`` on the free variables."""
    a, b, z = p[0], p[1], p[2]
    h = (z * z - 1.0) / z
    dh = 1.0 + 1.0 / (z * z)
    d2h = -2.0 / (z * z * z)
    k = (1.0 + z) ** 2 / z
    dk = 1.0 - 1.0 / (z * z)
    d2k = 2.0 / (z * z * z)
    s_aa = 0.0
    s_bb = 0.0
    s_az = 0.0
    s_bz = 0.0
    s_zz = 0.0
    for m in range(3):
        sign = 1.0 if m == 0 else -1.0
        c1h, c2h, c1k, c2k = coef[m, 0, 0], coef[m, 0, 1], coef[m, 1, 0], coef[m, 1, 1]
        rw = r[m] * sq_w[m]
        s_aa += rw * (2.0 * c2h * h + 2.0 * c2k * k)
        s_bb += rw * sign * (2.0 * c2h * h + 2.0 * c2k * k)
        s_az += rw * (dh * (c1h + 2.0 * c2h * a) + dk * (c1k + 2.0 * c2k * a))
        s_bz += rw * sign * (dh * (c1h + 2.0 * c2h * b) + dk * (c1k + 2.0 * c2k * b))
        ph = c1h * a + c2h * a * a + sign * (c1h * b + c2h * b * b)
        pk = c1k * a + c2k * a * a + sign * (c1k * b + c2k * b * b)
        s_zz += rw * (d2h * ph + d2k * pk)
    if free[0] != 0.0:
        H[0, 0] += s_aa
        if free[2] != 0.0:
            H[0, 2] += s_az
            H[2, 0] += s_az
    if free[1] != 0.0:
        H[1, 1] += s_bb
        if free[2] != 0.0:
            H[1, 2] += s_bz
            H[2, 1] += s_bz
    if free[2] != 0.0:
        H[2, 2] += s_zz


@numba.njit(cache=True, _nrt=False, inline="always")
def _fin_jacobian(x, left, c, coef, kmode, table, kpoly, grid, kbuf, wbuf, sq_w, z, o1, o2, col_x, col_z,
                  with_z):  # fmt: skip
    """The Jacobian columns of :func:`_residual` that one fin's squared amplitude ``x`` changes (the
    right fin, ``left`` False, or the left one), with the other fin as it is: ``col_x[m]`` (d/dx)
    and, ``with_z``, ``col_z[m]`` (d/dzeta) from the other fin's terms at the current point (right
    fin varied: ``o1 = f_z K_l``, ``o2 = f K_l,s / zeta`` of the left fin; left fin varied: ``o1``
    the right fin's ``f_z K_r + f K_r,s / zeta``). The same operations in the same order as
    :func:`_residual`: bitwise its values. ``c`` is the :func:`_zeta_terms` row of ``z``."""
    row = 3 if left else 0
    _fin_k(kmode, table, kpoly, grid, c, math.sqrt(max(x, 0.0)), kbuf, row, wbuf, with_z)
    h, dh, k, dk = c[1], c[2], c[3], c[4]
    for m in range(3):
        sign = (1.0 if m == 0 else -1.0) if left else 1.0  # 1.0 * y is y: the right fin's form
        c1h, c2h, c1k, c2k = coef[m, 0, 0], coef[m, 0, 1], coef[m, 1, 0], coef[m, 1, 1]
        ph = c1h * x + c2h * x * x
        pk = c1k * x + c2k * x * x
        f = sign * (h * ph + k * pk)
        f_x = sign * (h * (c1h + 2.0 * c2h * x) + k * (c1k + 2.0 * c2k * x))
        kf, kf_s, kf_a = kbuf[row, m], kbuf[row + 1, m], kbuf[row + 2, m]
        col_x[m] = sq_w[m] * (f_x * kf + f * kf_a)
        if with_z:
            f_z = sign * (dh * ph + dk * pk)
            if left:
                col_z[m] = sq_w[m] * (o1[m] + f_z * kf + f * kf_s / z)
            else:
                col_z[m] = sq_w[m] * (f_z * kf + f * kf_s / z + o1[m] + o2[m])


@numba.njit(cache=True, _nrt=False, inline="always")
def _fin_z_terms(x, left, c, coef, kmode, table, kpoly, grid, kbuf, wbuf, z, t1, t2):
    """One fin's terms of the zeta column of :func:`_residual`: ``t1[m] = f_z K``, ``t2[m] =
    f K_s / zeta`` (bitwise as there)."""
    row = 3 if left else 0
    _fin_k(kmode, table, kpoly, grid, c, math.sqrt(max(x, 0.0)), kbuf, row, wbuf)
    h, dh, k, dk = c[1], c[2], c[3], c[4]
    for m in range(3):
        sign = (1.0 if m == 0 else -1.0) if left else 1.0
        c1h, c2h, c1k, c2k = coef[m, 0, 0], coef[m, 0, 1], coef[m, 1, 0], coef[m, 1, 1]
        ph = c1h * x + c2h * x * x
        pk = c1k * x + c2k * x * x
        f = sign * (h * ph + k * pk)
        f_z = sign * (dh * ph + dk * pk)
        t1[m] = f_z * kbuf[row, m]
        t2[m] = f * kbuf[row + 1, m] / z


@numba.njit(cache=True, nogil=True, _nrt=False, inline="always")
def _second_order_fd(p, r, v, sq_w, coef, kmode, k_right, k_left, kpoly, grid, kbuf, wbuf, zc, free, lo, hi,
                     q, r_tmp, j_plus, j_minus, H):  # fmt: skip
    """Add ``sum_m r_m d^2 r_m / dp_i dp_j`` (central differences of the analytic Jacobian, step
    ``1e-7`` of the box) to ``H`` on the free variables; ``q``, ``r_tmp``, ``j_plus``,
    ``j_minus`` are scratch.

    A step in one fin's squared amplitude changes only that fin's terms: they alone are
    recomputed (:func:`_fin_jacobian`), and the other fin's column, which does not change, gives
    an exact zero that is not added. A step in zeta recomputes everything (:func:`_residual_z`
    with the cache row 1). The values added to ``H`` are bitwise those of central differences of
    full :func:`_residual` calls.
    """
    z = p[2]
    _zeta_terms(z, kmode, kpoly, zc, 0)
    c = zc[0]
    with_z = free[2] != 0.0
    o1, o2 = r_tmp, q  # the other fin's terms of the zeta column (scratch until q is needed)
    for j in range(3):
        if free[j] == 0.0:
            continue
        eps = 1e-7 * (hi[j] - lo[j])
        if j == 2:
            for i in range(3):
                q[i] = p[i]
            q[2] = p[2] + eps
            _residual_z(q, v, sq_w, coef, kmode, k_right, k_left, kpoly, grid, r_tmp, j_plus, kbuf, wbuf, zc,
                        1)  # fmt: skip
            q[2] = p[2] - eps
            _residual_z(q, v, sq_w, coef, kmode, k_right, k_left, kpoly, grid, r_tmp, j_minus, kbuf, wbuf, zc,
                        1)  # fmt: skip
        else:
            left = j == 1
            table = k_left if left else k_right
            if with_z:
                if left:  # the right fin's f_z K + f K_s / zeta
                    _fin_z_terms(p[0], False, c, coef, kmode, k_right, kpoly, grid, kbuf, wbuf, z, o1, o2)
                    for m in range(3):
                        o1[m] = o1[m] + o2[m]
                else:
                    _fin_z_terms(p[1], True, c, coef, kmode, k_left, kpoly, grid, kbuf, wbuf, z, o1, o2)
            _fin_jacobian(p[j] + eps, left, c, coef, kmode, table, kpoly, grid, kbuf, wbuf, sq_w, z, o1, o2,
                          j_plus[:, j], j_plus[:, 2], with_z)  # fmt: skip
            _fin_jacobian(p[j] - eps, left, c, coef, kmode, table, kpoly, grid, kbuf, wbuf, sq_w, z, o1, o2,
                          j_minus[:, j], j_minus[:, 2], with_z)  # fmt: skip
        for i in range(3):
            if free[i] == 0.0 or (i != j and i != 2 and j != 2):  # the other fin's column: exact 0
                continue
            acc = 0.0
            for m in range(3):
                acc += r[m] * (j_plus[m, i] - j_minus[m, i]) / (2.0 * eps)
            H[i, j] += 0.5 * acc
            H[j, i] += 0.5 * acc


@numba.njit(cache=True, nogil=True, _nrt=False)
def polish(p, lo, hi, model, max_iter, work, rtol):
    """Bound-constrained damped Newton (Levenberg-Marquardt on the full Hessian) from ``p``.

    The Hessian of (39) is ``J^T J + sum_m r_m d^2 r_m``; the second term (central differences
    of the analytic Jacobian) matters because the optimum of an unattainable target has a large
    residual, where plain Gauss-Newton crawls. Variables at a bound with the gradient pointing
    outwards are held, and so is a variable with ``lo == hi`` (used to pin zeta); steps are
    projected onto the box and accepted only if the cost drops. Returns the final cost; ``p`` is
    updated in place. Uses rows 0-26 of ``work.ws``; leaves the residuals and the Jacobian at the
    final ``p`` in rows 0 and 9-11, and its damping, iterations done and last decrease (NaN if it
    ended by a cost of 0 or no accepted step) in row 32.

    Resumption (``work.ws[33, 0]`` set, by :func:`_load_run`): ``p``'s amplitudes, the residuals,
    the Jacobian, the cost and row 32 are those a run from the same start with at least this
    ``rtol`` and at most this ``max_iter`` ended with, and the run continues from there: every
    iteration of that run is one this run would make (a larger ``rtol`` stops no later), so the
    result is bitwise that of a run from the start.
    """
    ws = work.ws
    r, rn, r_tmp, q, step, pn, free, g, gn_diag = (ws[0], ws[1], ws[2], ws[3], ws[4], ws[5], ws[6], ws[7],
                                                   ws[8])  # fmt: skip
    jac, jn, j_plus, j_minus, H, M = ws[9:12], ws[12:15], ws[15:18], ws[18:21], ws[21:24], ws[24:27]
    A = work.ws_a
    v, sq_w, coef, kmode, grid = model.v, model.sq_w, model.coef, model.kmode, model.grid
    k_right, k_left, kpoly = model.k_right, model.k_left, model.kpoly
    kbuf, wbuf, zc = work.kbuf, work.wbuf, work.zc
    _forget_zeta(zc)
    state, resume = ws[32], ws[33]
    k0 = 0
    last = np.nan
    lm = 1e-6
    if resume[0] != 0.0:
        resume[0] = 0.0
        f = resume[1]
        p[0], p[1] = ws[34, 0], ws[34, 1]
        lm, k0, last = state[0], int(state[1]), state[2]
        if last != last or last <= rtol * f:  # where that run stopped, this one stops
            return f
    else:
        f = _residual_z(p, v, sq_w, coef, kmode, k_right, k_left, kpoly, grid, r, jac, kbuf, wbuf, zc, 0)
    done = k0
    for it in range(k0, max_iter):
        if f == 0.0:
            last = np.nan
            break
        _half_gradient(jac, r, g)
        for i in range(3):
            held = hi[i] <= lo[i] or (p[i] <= lo[i] and g[i] > 0.0) or (p[i] >= hi[i] and g[i] < 0.0)
            free[i] = 0.0 if held else 1.0
        pinned = free[0] != 0.0 and free[1] != 0.0 and free[2] == 0.0
        _half_gauss_newton(jac, H, pinned)  # zeta pinned: the 2x2 solve reads no zeta-fin entry
        for i in range(3):
            gn_diag[i] = H[i, i]
        # second-order term sum_m r_m d^2 r_m / dp_i dp_j on the free variables
        if kmode == K_UNIT:
            _second_order_unit(p, r, sq_w, coef, free, H)
        else:
            _second_order_fd(p, r, v, sq_w, coef, kmode, k_right, k_left, kpoly, grid, kbuf, wbuf, zc, free,
                             lo, hi, q, r_tmp, j_plus, j_minus, H)  # fmt: skip
        trace = gn_diag[0] + gn_diag[1] + gn_diag[2]
        # the damping's diagonal scale, the same for every try
        d0 = gn_diag[0] + 1e-12 * trace
        d1 = gn_diag[1] + 1e-12 * trace
        d2 = gn_diag[2] + 1e-12 * trace
        h00, h01, h10, h11, mg0, mg1 = H[0, 0], H[0, 1], H[1, 0], H[1, 1], -g[0], -g[1]
        accepted = False
        fn = f
        for _try in range(40):
            if pinned:  # the 2x2 system in scalars: only its entries of M and -g are read
                ok = _solve_two(h00 + (lm * d0 + 1e-300), h01, h10, h11 + (lm * d1 + 1e-300), mg0, mg1, step)
            else:
                for i in range(3):
                    for j in range(3):
                        M[i, j] = H[i, j]
                M[0, 0] += lm * d0 + 1e-300
                M[1, 1] += lm * d1 + 1e-300
                M[2, 2] += lm * d2 + 1e-300
                for i in range(3):
                    q[i] = -g[i]
                ok = _solve_small(M, q, free, step, A)
            descent = 0.0
            for i in range(3):
                descent += g[i] * step[i]
            if not ok or not descent < 0.0:
                lm = max(lm * 10.0, 1e-6)
                continue
            same = True
            for i in range(3):
                pn[i] = min(max(p[i] + step[i], lo[i]), hi[i])
                same = same and pn[i] == p[i]
            if same:  # the step vanished in rounding: J(pn) is J(p) = f, no descent
                lm = max(lm * 10.0, 1e-6)
                continue
            fn = _residual_z(pn, v, sq_w, coef, kmode, k_right, k_left, kpoly, grid, rn, jn, kbuf, wbuf, zc,
                             0)  # fmt: skip
            if fn < f:
                accepted = True
                break
            lm = max(lm * 10.0, 1e-6)
        if not accepted:
            last = np.nan
            break
        for i in range(3):
            p[i] = pn[i]
            r[i] = rn[i]
            for j in range(3):
                jac[i, j] = jn[i, j]
        decrease = f - fn
        f = fn
        lm = lm / 10.0
        done = it + 1
        last = decrease
        if decrease <= rtol * f:
            break
    state[0], state[1], state[2] = lm, done, last
    return f


@numba.njit(cache=True, _nrt=False, inline="always")
def _half_gradient(jac, r, g):
    """``g = J^T r``, half the gradient of (39) (:func:`polish`, :func:`kkt_refine`)."""
    for i in range(3):
        g[i] = 0.0
        for m in range(3):
            g[i] += jac[m, i] * r[m]


@numba.njit(cache=True, _nrt=False, inline="always")
def _half_gauss_newton(jac, H, pinned):
    """``H = J^T J``, half the Gauss-Newton Hessian of (39); with ``pinned`` the entries between
    zeta and a fin are left as they are (a pinned-zeta step never reads them)."""
    for i in range(3):
        for j in range(3):
            if pinned and (i == 2) != (j == 2):
                continue
            acc = 0.0
            for m in range(3):
                acc += jac[m, i] * jac[m, j]
            H[i, j] = acc


@numba.njit(cache=True, _nrt=False, inline="always")
def _save_run(ws, a0, b0, p, f, out):
    """The record (:data:`_CK_LEN`) of the :func:`polish` run from ``(a0, b0)`` that just ended at
    ``p`` with cost ``f`` (its state from ``ws``) into ``out``."""
    out[0], out[1], out[2], out[3], out[4] = a0, b0, p[0], p[1], f
    out[5], out[6], out[7] = ws[32, 0], ws[32, 1], ws[32, 2]
    for m in range(3):
        out[8 + m] = ws[0, m]
        for j in range(3):
            out[11 + 3 * m + j] = ws[9 + m, j]


@numba.njit(cache=True, _nrt=False, inline="always")
def _load_run(ws, rec):
    """Make the next :func:`polish` resume the run of the record ``rec`` (:func:`_save_run`)."""
    ws[33, 0], ws[33, 1] = 1.0, rec[4]
    ws[34, 0], ws[34, 1] = rec[2], rec[3]
    ws[32, 0], ws[32, 1], ws[32, 2] = rec[5], rec[6], rec[7]
    for m in range(3):
        ws[0, m] = rec[8 + m]
        for j in range(3):
            ws[9 + m, j] = rec[11 + 3 * m + j]


@numba.njit(cache=True, _nrt=False, inline="always")
def _same_bits(x, y):
    """Whether two floats are the same number with the same sign (not NaN)."""
    return x == y and (x != 0.0 or math.copysign(1.0, x) == math.copysign(1.0, y))


@numba.njit(cache=True, nogil=True, _nrt=False)
def cost(p, model, work):
    """The model's cost (39) at ``p`` (scratch: rows 0 and 9-11 of ``work.ws``)."""
    ws = work.ws
    _forget_zeta(work.zc)
    return _residual(p, model.v, model.sq_w, model.coef, model.kmode, model.k_right, model.k_left,
                     model.kpoly, model.grid, ws[0], ws[9:12], work.kbuf, work.wbuf, work.zc)  # fmt: skip


@numba.njit(cache=True, nogil=True, _nrt=False)
def _positive_definite(M, free, idx, L):
    """Whether ``M`` restricted to the free variables is positive definite (Cholesky pivots > 0);
    ``idx`` (3, int) and ``L`` (3, 3) are scratch."""
    n = 0
    for i in range(3):
        if free[i] != 0.0:
            idx[n] = i
            n += 1
    for i in range(3):
        for j in range(3):
            L[i, j] = 0.0
    for i in range(n):
        for j in range(i + 1):
            acc = M[idx[i], idx[j]]
            for k in range(j):
                acc -= L[i, k] * L[j, k]
            if i == j:
                if not acc > 0.0:
                    return False
                L[i, i] = math.sqrt(acc)
            else:
                L[i, j] = acc / L[j, j]
    return n > 0


@numba.njit(cache=True, nogil=True, _nrt=False)
def _back_to_band(pn, fn, r, jac, lo, hi, free, v, sq_w, coef, kmode, k_right, k_left, kpoly, grid, kbuf,
                  wbuf, zc, j_tol, n_steps, gr):  # fmt: skip
    """Newton steps along the projected ``-grad J`` (free variables not pushed against a bound)
    until ``J(pn) <= j_tol``; ``r``, ``jac`` hold the residuals and Jacobian at ``pn`` on entry and
    are updated; ``gr`` (3) is scratch. Returns ``J(pn)``."""
    for _ in range(n_steps):
        if fn <= j_tol:
            break
        gg = 0.0
        for i in range(3):
            gr[i] = 0.0
            for m in range(3):
                gr[i] += jac[m, i] * r[m]
            if free[i] == 0.0 or (pn[i] <= lo[i] and gr[i] > 0.0) or (pn[i] >= hi[i] and gr[i] < 0.0):
                gr[i] = 0.0
            gg += 2.0 * gr[i] * gr[i]
        if gg <= 0.0:
            break
        step = (fn - j_tol) / gg * 1.0000001
        for i in range(3):
            pn[i] = min(max(pn[i] - step * gr[i], lo[i]), hi[i])
        fn = _residual(pn, v, sq_w, coef, kmode, k_right, k_left, kpoly, grid, r, jac, kbuf, wbuf, zc)
    return fn


@numba.njit(cache=True, nogil=True)
def kkt_refine(p, lo, hi, model, j_tol, max_iter, work):
    """Local refinement of the tie-break: ``min a + b`` subject to ``J(p) <= j_tol`` near ``p``.

    Each step minimises ``a + b`` over the quadratic model ``J + g.d + d.H d / 2 <= j_tol``
    (``g``, ``H`` the exact gradient and Hessian of (39) on the free variables; closed form
    ``d = -H^-1 (nu e + g)``, ``nu = sqrt((2 (j_tol - J) + g.H^-1 g) / e.H^-1 e)``, ``e = (1, 1, 0)``;
    ``H`` shifted to positive definite if needed; a variable at a bound the step would cross is
    held), backtracked by halving, and returned to the band by Newton steps along ``-g`` (a
    second-order correction) before it is accepted, which requires ``a + b`` to fall. A start
    outside the band is first returned to it by single damped-Newton steps on ``J``
    (:func:`polish`; left as is if 30 do not suffice). ``p`` is updated in place; returns its
    cost.
    """
    v, sq_w, coef, kmode, grid = model.v, model.sq_w, model.coef, model.kmode, model.grid
    k_right, k_left, kpoly = model.k_right, model.k_left, model.kpoly
    kbuf, wbuf, zc = work.kbuf, work.wbuf, work.zc
    _forget_zeta(zc)
    r, r_tmp, q, free = np.empty(3), np.empty(3), np.empty(3), np.empty(3)
    jac, j_plus, j_minus = np.empty((3, 3)), np.empty((3, 3)), np.empty((3, 3))
    g, H, M, x, y, d, pn, e = (np.empty(3), np.empty((3, 3)), np.empty((3, 3)), np.empty(3), np.empty(3),
                               np.empty(3), np.empty(3), np.empty(3))  # fmt: skip
    A4 = np.empty((3, 4))
    gr, idx, L = np.empty(3), np.empty(3, dtype=np.int64), np.empty((3, 3))
    f = _residual(p, v, sq_w, coef, kmode, k_right, k_left, kpoly, grid, r, jac, kbuf, wbuf, zc)
    if not f <= j_tol:
        # back into the band by damped-Newton steps on J (one at a time, stopping inside)
        for i in range(3):
            pn[i] = p[i]
        fn = f
        for _restore in range(30):
            fn = polish(pn, lo, hi, model, 1, work, 0.0)
            if fn <= j_tol:
                break
        if not fn <= j_tol:
            return f
        for i in range(3):
            p[i] = pn[i]
        f = _residual(p, v, sq_w, coef, kmode, k_right, k_left, kpoly, grid, r, jac, kbuf, wbuf, zc)
    for _ in range(max_iter):
        s = p[0] + p[1]
        if s <= 0.0:
            break
        _half_gradient(jac, r, g)  # as in polish
        _half_gauss_newton(jac, H, False)
        for i in range(3):
            free[i] = 1.0 if hi[i] > lo[i] else 0.0
        # held a priori: an amplitude at 0 (it could only grow), zeta at a bound where the cost
        # rises inwards (as in polish)
        for i in range(2):
            if p[i] <= lo[i]:
                free[i] = 0.0
        if (p[2] <= lo[2] and g[2] > 0.0) or (p[2] >= hi[2] and g[2] < 0.0):
            free[2] = 0.0
        if kmode == K_UNIT:
            _second_order_unit(p, r, sq_w, coef, free, H)
        else:
            _second_order_fd(p, r, v, sq_w, coef, kmode, k_right, k_left, kpoly, grid, kbuf, wbuf, zc, free,
                             lo, hi, q, r_tmp, j_plus, j_minus, H)  # fmt: skip
        # full gradient 2 g, Hessian 2 H: the closed form below uses g and H of J / 2 with the
        # half budget (j_tol - f) / 2, which is the same step
        half = 0.5 * (j_tol - f)
        trace = abs(H[0, 0]) + abs(H[1, 1]) + abs(H[2, 2]) + 1e-300
        ok = False
        for _attempt in range(8):
            e[0], e[1], e[2] = free[0], free[1], 0.0
            shift = 0.0
            for _reg in range(30):
                for i in range(3):
                    for j in range(3):
                        M[i, j] = H[i, j]
                    M[i, i] += shift
                if _positive_definite(M, free, idx, L) and _solve_small(M, e, free, x, A4) and _solve_small(
                    M, g, free, y, A4
                ):
                    a_val = e[0] * x[0] + e[1] * x[1]
                    c_val = g[0] * y[0] + g[1] * y[1] + g[2] * y[2]
                    if a_val > 0.0 and c_val >= 0.0:
                        break
                shift = max(shift * 10.0, 1e-10 * trace)
            else:
                break
            nu = math.sqrt(max(2.0 * half + c_val, 0.0) / a_val)
            crossed = False
            for i in range(3):
                d[i] = -(nu * x[i] + y[i]) if free[i] != 0.0 else 0.0
                if free[i] != 0.0 and ((p[i] <= lo[i] and d[i] < 0.0) or (p[i] >= hi[i] and d[i] > 0.0)):
                    free[i] = 0.0
                    crossed = True
            if not crossed:
                ok = True
                break
        if not ok or free[0] + free[1] == 0.0:
            break
        accepted = False
        t = 1.0  # first try: the full step, or up to the first bound it meets
        for i in range(3):
            if d[i] < 0.0 and p[i] + t * d[i] < lo[i]:
                t = (lo[i] - p[i]) / d[i]
            elif d[i] > 0.0 and p[i] + t * d[i] > hi[i]:
                t = (hi[i] - p[i]) / d[i]
        for _ls in range(30):
            for i in range(3):
                pn[i] = min(max(p[i] + t * d[i], lo[i]), hi[i])
            fn = _residual(pn, v, sq_w, coef, kmode, k_right, k_left, kpoly, grid, r_tmp, j_plus, kbuf, wbuf,
                           zc)  # fmt: skip
            fn = _back_to_band(pn, fn, r_tmp, j_plus, lo, hi, free, v, sq_w, coef, kmode, k_right, k_left,
                               kpoly, grid, kbuf, wbuf, zc, j_tol, 3, gr)  # fmt: skip
            if fn <= j_tol and pn[0] + pn[1] < s:
                accepted = True
                break
            t *= 0.5
        if not accepted:
            break
        decrease = s - (pn[0] + pn[1])
        for i in range(3):
            p[i] = pn[i]
        f = _residual(p, v, sq_w, coef, kmode, k_right, k_left, kpoly, grid, r, jac, kbuf, wbuf, zc)
        if decrease <= 1e-12 * s:
            break
    return f


@numba.njit(cache=True, nogil=True, _nrt=False)
def _crossing(s_in, s_out, start, model, level, inner_iter, s_tol, work, q, lo, hi, best, warm):
    """Walk the valley floor from ``s_in`` (profile ``<= level``) towards ``s_out`` (above it):
    Illinois regula falsi on ``phi(s) - level``, warm-started from the inside end; ``best``
    (a, b, zeta, a + b) becomes the inside floor point of least ``a + b`` seen; ``warm`` (2) is
    scratch."""
    f_in = profile(s_in, start, model, inner_iter, work, q, lo, hi) - level
    s_amp_in = q[0] + q[1]
    f_out = profile(s_out, start, model, inner_iter, work, q, lo, hi) - level
    if not f_in <= 0.0 or not f_out > 0.0 or q[0] + q[1] >= s_amp_in:
        return  # no crossing, or the amplitude grows that way
    warm[0], warm[1] = start[0], start[1]
    side = 0
    for _ in range(60):
        if abs(s_out - s_in) <= s_tol:
            break
        sc = s_out - f_out * (s_out - s_in) / (f_out - f_in)
        if not (min(s_in, s_out) < sc < max(s_in, s_out)):
            sc = 0.5 * (s_in + s_out)
        fc = profile(sc, warm, model, inner_iter, work, q, lo, hi) - level
        if fc <= 0.0:
            s_in, f_in = sc, fc
            warm[0], warm[1] = q[0], q[1]
            if q[0] + q[1] < best[3]:
                best[0], best[1], best[2], best[3] = q[0], q[1], q[2], q[0] + q[1]
            if side == -1:
                f_out *= 0.5
            side = -1
        else:
            s_out, f_out = sc, fc
            if side == 1:
                f_in *= 0.5
            side = 1


@numba.njit(cache=True, nogil=True)
def floor_walk(model, s_nodes, start, level, inner_iter, s_tol):
    """The valley floor's point of least amplitude with profile cost ``<= level``, in the basin of
    ``start`` (the tie-break's walk along zeta).

    From ``start = (a, b, zeta)`` the floor (the minimum of (39) over ``(a, b)`` at fixed zeta,
    :func:`profile`, each warm-started from the previous one) is followed node by node of
    ``s_nodes`` (log zeta) both ways while it stays ``<= level`` and its amplitude falls, and
    between the last node inside and the first outside to the crossing ``phi = level``
    (:func:`_crossing`; not where the amplitude grows towards the outside node). Returns
    ``(a, b, zeta)``.
    """
    n = s_nodes.shape[0]
    work = _new_work()
    q, lo, hi = np.empty(3), np.empty(3), np.empty(3)
    best = np.empty(4)
    best[0], best[1], best[2], best[3] = start[0], start[1], start[2], start[0] + start[1]
    s0 = math.log(start[2])
    warm, warm_c = np.empty(2), np.empty(2)
    for direction in (-1, 1):
        warm[0], warm[1] = start[0], start[1]
        s_in = s0
        j = 0
        while j < n and s_nodes[j] <= s0 + s_tol:  # first node strictly above s0
            j += 1
        if direction == -1:
            j = n - 1
            while j >= 0 and s_nodes[j] >= s0 - s_tol:  # first node strictly below s0
                j -= 1
        amp_in = start[0] + start[1]
        while 0 <= j < n:
            f = profile(s_nodes[j], warm, model, inner_iter, work, q, lo, hi)
            if f <= level:
                if q[0] + q[1] >= amp_in:
                    break  # the amplitude grows this way: the floor's least is behind
                s_in, amp_in = s_nodes[j], q[0] + q[1]
                warm[0], warm[1] = q[0], q[1]
                if q[0] + q[1] < best[3]:
                    best[0], best[1], best[2], best[3] = q[0], q[1], q[2], q[0] + q[1]
                j += direction
                continue
            _crossing(s_in, s_nodes[j], warm, model, level, inner_iter, s_tol, work, q, lo, hi, best, warm_c)
            break
    out = np.empty(3)
    out[0], out[1], out[2] = best[0], best[1], best[2]
    return out


@numba.njit(cache=True, _nrt=False, inline="always")
def _copy3(dst, src):
    """``dst[:3] = src[:3]`` without a temporary."""
    dst[0], dst[1], dst[2] = src[0], src[1], src[2]


_GOLDEN = 0.5 * (math.sqrt(5.0) - 1.0)


@numba.njit(cache=True, nogil=True, _nrt=False)
def profile(s, best, model, inner_iter, work, q, lo, hi):
    """``phi(s) = min over (a, b) of (39)`` at ``zeta = exp(s)``, warm-started from ``best``;
    the minimiser is left in ``q`` (``lo``, ``hi``: scratch for the pinned box)."""
    grid = model.grid
    z = min(max(math.exp(s), grid[5]), grid[6])
    lo[0], lo[1], lo[2] = 0.0, 0.0, z
    hi[0], hi[1], hi[2] = grid[4], grid[4], z
    q[0], q[1], q[2] = best[0], best[1], z
    return polish(q, lo, hi, model, inner_iter, work, 1e-15)


@numba.njit(cache=True, nogil=True, _nrt=False)
def _profile_slope(s, start, model, inner_iter, work, q, lo, hi):
    """``(phi(s), dphi/ds)``; the slope by the envelope theorem, ``dJ/dzeta * zeta`` at the
    inner minimiser (left in ``q``), which holds with active amplitude bounds too. The residuals
    and the Jacobian at ``q`` are the ones :func:`polish` leaves in ``work.ws`` (rows 0, 9-11:
    computed at its final point, the same operations as a fresh :func:`residual` there)."""
    f = profile(s, start, model, inner_iter, work, q, lo, hi)
    r = work.ws[0]
    jac = work.ws[9:12]
    g = 0.0
    for m in range(3):
        g += 2.0 * r[m] * jac[m, 2]
    return f, g * q[2]


@numba.njit(cache=True, nogil=True, _nrt=False)
def _golden(p, s_lo, s_hi, model, inner_iter, s_tol, work):
    """Golden-section search in ``log zeta`` over ``[s_lo, s_hi]`` of the profile ``phi``
    (exact 2-D minimisation in ``(a, b)`` for each zeta); ``p`` becomes the best point seen.
    The fallback of :func:`nested` when the slopes at the ends do not bracket a minimum."""
    ws = work.ws
    q, best, lo, hi = ws[27], ws[28], ws[29], ws[30]
    _copy3(best, p)
    f_best = profile(math.log(p[2]), best, model, inner_iter, work, q, lo, hi)
    _copy3(best, q)
    lo_s, hi_s = s_lo, s_hi
    c = hi_s - _GOLDEN * (hi_s - lo_s)
    d = lo_s + _GOLDEN * (hi_s - lo_s)
    fc = profile(c, best, model, inner_iter, work, q, lo, hi)
    if fc < f_best:
        f_best = fc
        _copy3(best, q)
    fd = profile(d, best, model, inner_iter, work, q, lo, hi)
    if fd < f_best:
        f_best = fd
        _copy3(best, q)
    while hi_s - lo_s > s_tol:
        if fc <= fd:
            hi_s, d, fd = d, c, fc
            c = hi_s - _GOLDEN * (hi_s - lo_s)
            fc = profile(c, best, model, inner_iter, work, q, lo, hi)
            if fc < f_best:
                f_best = fc
                _copy3(best, q)
        else:
            lo_s, c, fc = c, d, fd
            d = lo_s + _GOLDEN * (hi_s - lo_s)
            fd = profile(d, best, model, inner_iter, work, q, lo, hi)
            if fd < f_best:
                f_best = fd
                _copy3(best, q)
    _copy3(p, best)
    return f_best


@numba.njit(cache=True, nogil=True, _nrt=False)
def nested(p, s_lo, s_hi, model, inner_iter, s_tol, work, resume):
    """Minimise the profile ``phi(s)`` (exact 2-D minimisation in ``(a, b)`` at ``zeta = e^s``)
    over ``[s_lo, s_hi]`` by a root search on its slope (Illinois regula falsi, bisection
    safeguard) when the end slopes bracket a minimum, else by golden section; ``p`` becomes the
    best point seen, returns its cost. Where ``resume[0]`` (``resume[1]``) is marked (index
    :data:`_CK_LEN`), the profile at ``s_lo`` (``s_hi``) resumes that :func:`polish` run, one from
    ``p``'s amplitudes at that zeta (:func:`fast_solve`): bitwise the same profile, fewer
    iterations."""
    ws = work.ws
    q, best, lo, hi = ws[27], ws[28], ws[29], ws[30]
    grid = model.grid
    start = ws[31]  # (a, b) of the warm start
    start[0], start[1] = p[0], p[1]
    f_best = np.inf
    if resume[0, _CK_LEN] != 0.0:
        _load_run(ws, resume[0])
    fa, ga = _profile_slope(s_lo, start, model, inner_iter, work, q, lo, hi)
    if fa < f_best:
        f_best = fa
        _copy3(best, q)
    if resume[1, _CK_LEN] != 0.0:
        _load_run(ws, resume[1])
    fb, gb = _profile_slope(s_hi, start, model, inner_iter, work, q, lo, hi)
    if fb < f_best:
        f_best = fb
        _copy3(best, q)
    sa, sb = s_lo, s_hi
    if ga < 0.0 < gb:
        side = 0
        same = 0
        for _ in range(200):
            if abs(sb - sa) < s_tol:
                break
            sc = sb - gb * (sb - sa) / (gb - ga)
            # bisection after two retentions of the same end: the bracket then at least halves
            # every third step even where the slope spans many decades (a wall of phi)
            if same >= 2 or not (min(sa, sb) < sc < max(sa, sb)):
                sc = 0.5 * (sa + sb)
                same = 0
            start[0], start[1] = best[0], best[1]
            fc, gc = _profile_slope(sc, start, model, inner_iter, work, q, lo, hi)
            if fc < f_best:
                f_best = fc
                _copy3(best, q)
            if gc == 0.0:
                break
            if gc * gb > 0.0:
                sb, gb = sc, gc
                if side == 1:
                    ga *= 0.5
                    same += 1
                side = 1
            else:
                sa, ga = sc, gc
                if side == -1:
                    gb *= 0.5
                    same += 1
                side = -1
        _copy3(p, best)
        return f_best
    _copy3(p, best)
    if (ga >= 0.0 and s_lo <= math.log(grid[5]) + 1e-12) or (gb <= 0.0 and s_hi >= math.log(grid[6]) - 1e-12):
        return f_best  # the minimum is at the domain's end of the bracket
    return _golden(p, s_lo, s_hi, model, inner_iter, s_tol, work)


@numba.njit(cache=True, _nrt=False, inline="always")
def _argmin(row):
    """``np.argmin(row)`` (the first least value; the first NaN if there is one) in one pass that
    tests for NaN only where the value does not fall."""
    k_min = 0
    best = row[0]
    if best != best:
        return 0
    for k in range(1, row.shape[0]):
        x = row[k]
        if x < best:
            best = x
            k_min = k
        elif x != x:
            return k
    return k_min


@numba.njit(cache=True, _nrt=False, inline="always")
def _above(e, up):
    """The side of the sign change of ``e`` (``e >= 0`` for ``up``, else ``e < 0``)."""
    return (e >= 0.0) == up


@numba.njit(cache=True, nogil=True, _nrt=False)
def _grid_scan(right, left_t, i, v0, v1, v2, w0, w1, w2, row, j0):
    """The best grid pair ``(cost, j, k)`` of zeta node ``i``: the first least cost over the rows
    ``j`` (right fin) in order, and in row ``j`` its first least (:func:`_argmin` of ``row[k] =
    sum_m w_m e_m^2``, ``e_m = right[i, j, m] - v_m + left_t[i, m, k]``); a row with a NaN never
    counts; ``(inf, 0, 0)`` if no row does. ``row`` (n_amp) is scratch.

    Row ``j0`` (the previous node's best row: a low cost early) is visited first, then the others
    in order, a row replacing the best if lower, or as low with a lower ``j``: the pair the plain
    scan in order finds. A row that provably cannot replace the best is skipped: each ``row[k]``
    is at least its yaw term ``w_2 e_2^2`` (the other terms are not negative, and rounding is
    monotone), and where the left fin's yaw inputs are finite and monotone in ``k`` that term, as
    rounded, falls and then rises along the row, so its least value is at the sign change of
    ``e_2`` (found by a pointer that moves with ``j``); and the argmin is taken only of a row with
    a value that would replace the best. The skipped rows change nothing: the same pair, bitwise.
    """
    n_a = right.shape[1]
    l0 = left_t[i, 0]
    l1 = left_t[i, 1]
    l2 = left_t[i, 2]
    prune = not w0 < 0.0 and not w1 < 0.0 and 0.0 < w2 < np.inf
    up = prune
    down = prune
    for k in range(n_a):
        if not math.isfinite(l2[k]):
            up = down = False
        if k > 0 and not l2[k - 1] <= l2[k]:
            up = False
        if k > 0 and not l2[k - 1] >= l2[k]:
            down = False
    prune = up or down
    if not 0 <= j0 < n_a:
        j0 = 0
    b = 0  # the row's first k on the far side of e_2's sign change
    c_best = np.inf
    j_best = n_a  # none yet: no tie wins against it (a cost as low as inf never replaces)
    k_best = 0
    for t in range(n_a + 1):
        if t == 0:
            j = j0
        else:
            j = t - 1
            if j == j0:
                continue
        r0 = right[i, j, 0] - v0
        r1 = right[i, j, 1] - v1
        r2 = right[i, j, 2] - v2
        tie = j < j_best and c_best < np.inf  # an equal cost replaces the best
        if prune and math.isfinite(r2):
            while b > 0 and _above(r2 + l2[b - 1], up):
                b -= 1
            while b < n_a and not _above(r2 + l2[b], up):
                b += 1
            lb = np.inf
            if b > 0:
                e2 = r2 + l2[b - 1]
                lb = w2 * e2 * e2
            if b < n_a:
                e2 = r2 + l2[b]
                t2 = w2 * e2 * e2
                if t2 < lb:
                    lb = t2
            if lb > c_best or (lb >= c_best and not tie):
                continue
        lower = False
        for k in range(n_a):  # branch-free, vectorisable
            e0 = r0 + l0[k]
            e1 = r1 + l1[k]
            e2 = r2 + l2[k]
            x = w0 * e0 * e0 + w1 * e1 * e1 + w2 * e2 * e2
            row[k] = x
            lower |= (x < c_best) | (tie & (x == c_best))
        if not lower:  # no value that would replace the best (NaN would not): skip the argmin
            continue
        k_min = _argmin(row)
        x = row[k_min]
        if x < c_best or (tie and x == c_best):
            c_best, j_best, k_best = x, j, k_min
    if j_best == n_a:
        j_best = 0
    return c_best, j_best, k_best


@numba.njit(cache=True, nogil=True)
def zeta_profile(model, tables, inner_iter, work, phi, pa, pb, grid_best, backward):
    """:func:`_zeta_profile` (see there), the records of its runs discarded."""
    runs = np.full((2, tables.right.shape[0], _CK_LEN), np.nan)
    _zeta_profile(model, tables, inner_iter, work, phi, pa, pb, grid_best, backward, runs)


@numba.njit(cache=True, nogil=True)
def _zeta_profile(model, tables, inner_iter, work, phi, pa, pb, grid_best, backward, runs):
    """Profile ``phi_i = min over (a, b) of (39)`` at every zeta node ``i``.

    The 3-D grid (two per-fin tables sharing zeta) gives, for each zeta node, its best
    amplitude pair; from it, and from the previous node's solution (continuation), a 2-D
    damped Newton in ``(a, b) = (gamma_AR^2, gamma_AL^2)`` finds the minimum. Fills ``phi``,
    ``pa``, ``pb`` and ``grid_best = (i, j, k, cost)`` of the best grid node. With
    ``backward`` a second, backward continuation pass follows (a basin found at a high zeta
    may extend to lower ones). The records (:func:`_save_run`) of the continued runs go to
    ``runs[0, i]`` (forward, from node ``i - 1``'s solution) and ``runs[1, i]`` (backward, from
    node ``i + 1``'s); the other rows are left as they are.
    """
    right, left, a_nodes, s_nodes = tables.right, tables.left, tables.a_nodes, tables.s_nodes
    grid = model.grid
    # scalars, not array reads: the vectorised grid loop below must not reload them
    v0, v1, v2 = model.v[0], model.v[1], model.v[2]
    w0, w1, w2 = model.w[0], model.w[1], model.w[2]
    n_z, n_a = right.shape[0], right.shape[1]
    left_t = np.ascontiguousarray(left.transpose(0, 2, 1))
    ws = work.ws
    q, lo2, hi2 = ws[27], ws[29], ws[30]
    grid_best[3] = np.inf
    row = np.empty(n_a)
    j_best = 0
    for i in range(n_z):
        c_best, j_best, k_best = _grid_scan(right, left_t, i, v0, v1, v2, w0, w1, w2, row, j_best)
        if c_best < grid_best[3]:
            grid_best[0], grid_best[1], grid_best[2], grid_best[3] = i, j_best, k_best, c_best
        z = min(max(math.exp(s_nodes[i]), grid[5]), grid[6])
        lo2[0], lo2[1], lo2[2] = 0.0, 0.0, z
        hi2[0], hi2[1], hi2[2] = grid[4], grid[4], z
        # continuation from the previous node's solution, and a fresh start from this node's
        # best grid pair unless that lies within two grid cells of the continued start (the
        # same basin)
        da = 2.0 * (a_nodes[1] - a_nodes[0])
        phi[i] = np.inf
        fresh = i == 0 or abs(a_nodes[j_best] - pa[i - 1]) > da or abs(a_nodes[k_best] - pb[i - 1]) > da
        if i > 0:
            q[0], q[1], q[2] = pa[i - 1], pb[i - 1], z
            f = polish(q, lo2, hi2, model, inner_iter, work, 1e-8)
            _save_run(ws, pa[i - 1], pb[i - 1], q, f, runs[0, i])
            phi[i], pa[i], pb[i] = f, q[0], q[1]
        if fresh:
            q[0], q[1], q[2] = a_nodes[j_best], a_nodes[k_best], z
            f = polish(q, lo2, hi2, model, inner_iter, work, 1e-8)
            if f < phi[i]:
                phi[i], pa[i], pb[i] = f, q[0], q[1]
    if not backward:
        return
    for i in range(n_z - 2, -1, -1):
        z = min(max(math.exp(s_nodes[i]), grid[5]), grid[6])
        lo2[0], lo2[1], lo2[2] = 0.0, 0.0, z
        hi2[0], hi2[1], hi2[2] = grid[4], grid[4], z
        q[0], q[1], q[2] = pa[i + 1], pb[i + 1], z
        f = polish(q, lo2, hi2, model, inner_iter, work, 1e-8)
        _save_run(ws, pa[i + 1], pb[i + 1], q, f, runs[1, i])
        if f < phi[i]:
            phi[i], pa[i], pb[i] = f, q[0], q[1]


@numba.njit(cache=True, nogil=True)
def fast_solve(model, tables, opts, phi, pa, pb, cands):
    """Fast solution of (39) (see :mod:`fishlab.control.allocation.fast`). Returns
    ``(a, b, zeta, i, j, k)`` with ``(i, j, k)`` the best grid node; fills the zeta profile
    ``phi``, ``pa``, ``pb`` (one entry per zeta node, see :func:`zeta_profile`) and ``cands``
    (``n_polish + n_extra`` rows ``(a, b, zeta, cost)``: the polished local minimum of every
    candidate basin, cost ``inf`` in unused rows)."""
    s_nodes, grid = tables.s_nodes, model.grid
    n_polish, n_extra = opts.n_polish, opts.n_extra
    n_z = tables.right.shape[0]
    work = _new_work()
    grid_best = np.empty(4)
    runs = np.full((2, n_z, _CK_LEN), np.nan)
    _zeta_profile(model, tables, opts.profile_iter, work, phi, pa, pb, grid_best, model.kmode != K_UNIT, runs)
    # the n_polish lowest local minima of the profile (a plateau counts once)
    best_c = np.full(n_polish, np.inf)
    best_i = np.zeros(n_polish, dtype=np.int64)
    for i in range(n_z):
        c = phi[i]
        if c >= best_c[n_polish - 1]:
            continue
        if (i > 0 and phi[i - 1] <= c) or (i < n_z - 1 and phi[i + 1] < c):
            continue
        pos = n_polish - 1
        while pos > 0 and best_c[pos - 1] > c:
            best_c[pos] = best_c[pos - 1]
            best_i[pos] = best_i[pos - 1]
            pos -= 1
        best_c[pos] = c
        best_i[pos] = i
    # plus the n_extra lowest other nodes: the profile is a minimum over basins, and a basin's
    # own minimum can hide between nodes next to a node of a lower basin
    cand = np.full(n_polish + n_extra, -1, dtype=np.int64)
    n_cand = 0
    for c in range(n_polish):
        if math.isfinite(best_c[c]):
            cand[n_cand] = best_i[c]
            n_cand += 1
    order = np.argsort(phi)
    added = 0
    for idx in range(n_z):
        if added >= n_extra:
            break
        i = order[idx]
        taken = False
        for c in range(n_cand):
            taken = taken or cand[c] == i
        if not taken:
            cand[n_cand] = i
            n_cand += 1
            added += 1
    lo = np.array([0.0, 0.0, grid[5]])
    hi = np.array([grid[4], grid[4], grid[6]])
    out = np.empty(6)
    f_best = np.inf
    p = np.empty(3)
    s_tol = opts.zeta_tol * (s_nodes[n_z - 1] - s_nodes[0])
    for c in range(cands.shape[0]):
        cands[c, 3] = np.inf
    # the profile's runs the 1-D search would repeat: at node i - 1 from node i's solution (the
    # backward pass's), at node i + 1 from it (the forward pass's, if the backward one kept it);
    # they stopped no later (rtol 1e-8 >= 1e-15, profile_iter iterations <= inner_iter)
    resume = np.zeros((2, _CK_LEN + 1))
    for c in range(n_cand):
        i = cand[c]
        p[0], p[1], p[2] = pa[i], pb[i], min(max(math.exp(s_nodes[i]), grid[5]), grid[6])
        s_lo = s_nodes[max(i - 1, 0)]
        s_hi = s_nodes[min(i + 1, n_z - 1)]
        for e in range(2):
            node, row = (i - 1, 1) if e == 0 else (i + 1, 0)
            resume[e, _CK_LEN] = 0.0
            if opts.profile_iter >= 1 and 0 <= node < n_z:
                rec = runs[row, node]
                if _same_bits(rec[0], pa[i]) and _same_bits(rec[1], pb[i]) and rec[6] <= opts.inner_iter:
                    resume[e, :_CK_LEN] = rec
                    resume[e, _CK_LEN] = 1.0
        nested(p, s_lo, s_hi, model, opts.inner_iter, s_tol, work, resume)
        f = polish(p, lo, hi, model, opts.max_iter, work, 1e-15)
        cands[c, 0], cands[c, 1], cands[c, 2], cands[c, 3] = p[0], p[1], p[2], f
        if f < f_best:
            f_best = f
            out[0], out[1], out[2] = p[0], p[1], p[2]
    out[3], out[4], out[5] = grid_best[0], grid_best[1], grid_best[2]
    return out
