"""Tracking metrics as the paper defines them (section IV-B, Figs. 5-8).

* position error ``e_p(t) = ||(X, Y) - (X_r, Y_r)||`` in m (Fig. 5), orientation error
  ``e_psi(t) = |wrap(psi - psi_r)|`` in rad (Fig. 6);
* error scores: the time average of each error with its standard deviation over time (Fig. 7);
* control effort: the integrals over time of the right and left fin amplitudes, summed (Fig. 8),
  in rad s;
* solve time: the median wall-clock time of a control step;
* fins at the bound: the fraction of control steps in which either commanded amplitude lies
  within a tolerance of ``gamma_A,max`` (how often the inner loop saturates).

A metric over a time window (the steady state's last 40 s, the heading response from 150 s) is
NaN when the run does not cover its window, with a :class:`MetricWindowWarning` naming it.
"""

from __future__ import annotations

import warnings

import numpy as np

from fishlab.angles import wrap_angle

__all__ = [
    "METRIC_KEYS",
    "EXTRA_METRIC_KEYS",
    "HEADING_STEP_TIME",
    "fins_at_bound_fraction",
    "pinned_fraction",
    "position_error",
    "orientation_error",
    "error_score",
    "control_effort",
    "steady_state_mean",
    "window_fits",
    "MetricWindowWarning",
]

#: The keys of :meth:`fishlab.experiment.simulation.Trial.metrics` and of each controller's entry in
#: :meth:`fishlab.experiment.simulation.Experiment.summary` (docs/design.md, public API).
METRIC_KEYS = (
    "position_error_m",
    "position_error_std_m",
    "orientation_error_deg",
    "orientation_error_std_deg",
    "effort",
    "solve_time_s",
)
#: Further keys of :meth:`fishlab.experiment.simulation.Trial.metrics` (after :data:`METRIC_KEYS`):
#: the steady-state orientation error (deg), the fins-at-bound fraction (-) and the time in
#: contact with the tank walls (s).
EXTRA_METRIC_KEYS = ("steady_state_orientation_error_deg", "fins_at_bound_fraction", "wall_contact_s")
#: s: the paper's reference changes heading "particularly at t >= 150" (section IV-B); the
#: response to those changes is compared on the orientation error averaged from then on.
HEADING_STEP_TIME = 150.0


def _finite(a, name) -> np.ndarray:
    arr = np.asarray(a, dtype=float)
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite")
    return arr


def position_error(xy, xy_ref) -> np.ndarray:
    """Distance in m between positions ``xy`` (..., 2) and reference points ``xy_ref`` (..., 2)."""
    xy = _finite(xy, "xy")
    xy_ref = _finite(xy_ref, "xy_ref")
    if xy.shape != xy_ref.shape or xy.shape[-1] != 2:
        raise ValueError(f"position_error: shapes {xy.shape} and {xy_ref.shape} must match, last axis 2")
    return np.hypot(xy[..., 0] - xy_ref[..., 0], xy[..., 1] - xy_ref[..., 1])


def orientation_error(psi, psi_ref) -> np.ndarray:
    """``|wrap(psi - psi_ref)|`` in rad, in ``[0, pi]`` (headings in rad, any branch)."""
    psi = _finite(psi, "psi")
    psi_ref = _finite(psi_ref, "psi_ref")
    return np.abs(wrap_angle(psi - psi_ref))


def error_score(error) -> tuple[float, float]:
    """``(mean, std)`` over time of an error sampled on a uniform time grid (Fig. 7)."""
    e = _finite(error, "error")
    if e.ndim != 1 or e.size == 0:
        raise ValueError("error_score: need a non-empty 1-D error series")
    return float(e.mean()), float(e.std())


def control_effort(beat_start, beat_period, amplitude_right, amplitude_left, t_end: float,
                   t_start: float = 0.0) -> float:  # fmt: skip
    """``int (gamma_AR + gamma_AL) dt`` over ``[t_start, t_end]`` in rad s (Fig. 8).

    The amplitudes are piecewise constant, one value per executed fin beat (start ``beat_start``
    s, length ``beat_period`` s); beats straddling the window count by their overlap.
    """
    starts = _finite(beat_start, "beat_start")
    periods = _finite(beat_period, "beat_period") * np.ones_like(starts)
    aR = _finite(amplitude_right, "amplitude_right")
    aL = _finite(amplitude_left, "amplitude_left")
    if not (starts.shape == aR.shape == aL.shape) or starts.ndim != 1:
        raise ValueError("control_effort: beat arrays must be 1-D and of equal length")
    if np.any(periods <= 0) or np.any(aR < 0) or np.any(aL < 0):
        raise ValueError("control_effort: periods must be > 0 and amplitudes >= 0")
    if not t_end > t_start:
        raise ValueError(f"control_effort: t_end = {t_end} must exceed t_start = {t_start}")
    overlap = np.clip(np.minimum(starts + periods, t_end) - np.maximum(starts, t_start), 0.0, None)
    return float(np.sum((aR + aL) * overlap))


class MetricWindowWarning(UserWarning):
    """A metric's time window does not fit the series it is asked of: the metric is NaN."""


def window_fits(t, window: float, t_from: float | None = None) -> bool:
    """Whether a window of ``window`` s ending at the last time of ``t`` (s), or the window from
    ``t_from`` s to the end, lies inside the series (with a millisecond of slack)."""
    t = np.asarray(t, dtype=float)
    if t.size == 0:
        return False
    if t_from is not None:
        return bool(t[-1] > t_from)
    return bool(t[-1] - t[0] >= window - 1e-3)


def steady_state_mean(t, error, window: float) -> float:
    """Mean of ``error`` over the last ``window`` s of the uniform time grid ``t`` (s).

    A series shorter than ``window`` has no steady state to average: the result is NaN, with a
    :class:`MetricWindowWarning` naming the window and the series' length (it would otherwise
    be the mean over the whole run, under another name).
    """
    t = _finite(t, "t")
    e = _finite(error, "error")
    if t.shape != e.shape or t.ndim != 1 or t.size == 0:
        raise ValueError("steady_state_mean: t and error must be equal-length 1-D arrays")
    if not window > 0:
        raise ValueError(f"steady_state_mean: window must be > 0 s, got {window}")
    if not window_fits(t, window):
        warnings.warn(f"the steady-state window ({window:g} s, [metrics] steady_state_window of "
                      f"data/experiment.toml) is longer than the {t[-1] - t[0]:g} s run: the steady-state "
                      "error is NaN (run at least that long)", MetricWindowWarning, stacklevel=2)  # fmt: skip
        return float("nan")
    return float(e[t >= t[-1] - window].mean())


def pinned_fraction(amplitude_right, amplitude_left, bound: float, tolerance: float) -> float:
    """Fraction of control steps with one amplitude (rad) within ``tolerance`` (rad) of ``bound``
    (rad, ``gamma_A,max``) and the other within ``tolerance`` of 0: the fins pinned at the two ends
    of their range (a saturated turn)."""
    aR = _finite(amplitude_right, "amplitude_right")
    aL = _finite(amplitude_left, "amplitude_left")
    if aR.shape != aL.shape or aR.ndim != 1 or aR.size == 0:
        raise ValueError("pinned_fraction: need two non-empty 1-D amplitude arrays of equal length")
    if not (bound > 0 and tolerance >= 0):
        raise ValueError(f"pinned_fraction: bound = {bound} must be > 0, tolerance = {tolerance} >= 0")
    hi, lo = np.maximum(aR, aL), np.minimum(aR, aL)
    return float(np.mean((hi >= bound - tolerance) & (lo <= tolerance)))


def fins_at_bound_fraction(amplitude_right, amplitude_left, bound: float, tolerance: float) -> float:
    """Fraction of control steps in which either amplitude (rad) is within ``tolerance`` (rad) of
    ``bound`` (rad, ``gamma_A,max``): ``mean(max(gamma_AR, gamma_AL) >= bound - tolerance)``."""
    aR = _finite(amplitude_right, "amplitude_right")
    aL = _finite(amplitude_left, "amplitude_left")
    if aR.shape != aL.shape or aR.ndim != 1 or aR.size == 0:
        raise ValueError("fins_at_bound_fraction: need two non-empty 1-D amplitude arrays of equal length")
    if not (bound > 0 and tolerance >= 0):
        raise ValueError(f"fins_at_bound_fraction: bound = {bound} must be > 0, tolerance = {tolerance} >= 0")
    return float(np.mean(np.maximum(aR, aL) >= bound - tolerance))
