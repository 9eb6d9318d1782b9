"""Confidence intervals of the identification: bootstrap over experiments (section IV-A).

Experiments (segments) are drawn with replacement from an explicit ``numpy.random.Generator``
(:func:`resample_indices`). Stage 1 is refitted in full on every resample
(:func:`regression_bootstrap`); stage 2, a nonlinear fit with a few hundred simulations per
evaluation, uses the one-step (Gauss-Newton) bootstrap from its solution
(:func:`one_step_bootstrap`). :func:`percentile_interval` turns the resampled estimates into
percentile intervals.
"""

from __future__ import annotations

import numpy as np

from fishlab.identification.design import PARAMETERS
from fishlab.identification.regression import fit_parameters

__all__ = ["one_step_bootstrap", "percentile_interval", "regression_bootstrap", "resample_indices"]


def resample_indices(rng: np.random.Generator, n: int, count: int) -> list[np.ndarray]:
    """``count`` bootstrap resamples of ``range(n)`` (drawn with replacement, each of size ``n``)."""
    if not isinstance(rng, np.random.Generator):
        raise TypeError("resample_indices: rng must be a numpy.random.Generator")
    return [rng.integers(0, n, n) for _ in range(count)]


def regression_bootstrap(rows, picks, iterations: int = 30, lam0: float | None = None) -> np.ndarray:
    """Stage-1 estimates (B, 4) refitted (:func:`~fishlab.identification.regression.fit_parameters`)
    on each resample ``picks[b]`` of the segments' ``rows``, starting the alternation at ``lam0``."""
    return np.array([fit_parameters([rows[i] for i in p], iterations, lam0=lam0) for p in picks])


def one_step_bootstrap(theta, blocks, picks) -> np.ndarray:
    """Gauss-Newton step from ``theta`` with the experiments' normal equations re-weighted by
    bootstrap counts (the one-step bootstrap); nuisance states eliminated per experiment."""
    out = np.zeros((len(picks), 4))
    n = len(blocks)
    # per-experiment Schur complements: H_i = Jg'Jg - Jg'Jl (Jl'Jl)^-1 Jl'Jg, g_i likewise
    H = np.zeros((n, 4, 4))
    g = np.zeros((n, 4))
    for i, (Jg, Jl, r) in enumerate(blocks):
        A = Jl.T @ Jl + 1e-12 * np.eye(Jl.shape[1])
        P = Jg.T @ Jl @ np.linalg.inv(A)
        H[i] = Jg.T @ Jg - P @ Jl.T @ Jg
        g[i] = Jg.T @ r - P @ Jl.T @ r
    for b, pick in enumerate(picks):
        w = np.bincount(pick, minlength=n).astype(float)
        Hb = np.tensordot(w, H, axes=1)
        gb = w @ g
        out[b] = theta - np.linalg.lstsq(Hb, gb, rcond=None)[0]
    return out


def percentile_interval(samples: np.ndarray, level: float) -> dict:
    """``{name: (low, high)}`` percentile interval at ``level`` (in (0, 1)) of bootstrap
    ``samples`` (B, 4), in :data:`~fishlab.identification.design.PARAMETERS` order."""
    if not 0.0 < level < 1.0:
        raise ValueError("percentile_interval: level must be in (0, 1)")
    alpha = 0.5 * (1.0 - level)
    lo, hi = np.quantile(samples, [alpha, 1.0 - alpha], axis=0)
    return {k: (float(a), float(b)) for k, a, b in zip(PARAMETERS, lo, hi, strict=True)}
