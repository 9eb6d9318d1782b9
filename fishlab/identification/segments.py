"""Segmentation of an identification session into its experiments (section IV-A).

One experiment is a run of one constant single-fin command (one fin beating, the other still at
``gamma_0``) followed by a run with both fins still (coasting). :func:`segment_session` finds them
in the columns of a session log (:func:`fishlab.sessionlog.read_session`) and returns one
:class:`IdentificationSegment` per experiment: which rows are steady turning (for ``lambda``) and
which are coasting (for ``C_D, C_L, C_M``).

(The class is not called ``Experiment``: that name is the closed-loop experiment of
:mod:`fishlab.experiment.simulation`.)
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np

from fishlab.identification.design import IdentificationDesign
from fishlab.params import RobotParams

__all__ = ["IdentificationSegment", "segment_session"]


@dataclass(frozen=True)
class IdentificationSegment:
    """One identification experiment found in a session (rows of its log, times, fin setting).

    Attributes
    ----------
    side : "right" or "left" (the active fin).  gamma_A : rad.  zeta : -.
    turning : slice of rows averaged for lambda (whole steady beats).
    coasting : slice of rows used for the coasting regression (may be empty).
    coast_all : slice of every row of the still run after the stop (output-error refinement).
    t_start : s, start of the experiment's first beat.  t_stop : s, time the fins stopped.
    beats : whole beats between ``t_start`` and ``t_stop``.
    """

    side: str
    gamma_A: float
    zeta: float
    turning: slice
    coasting: slice
    coast_all: slice
    t_start: float
    t_stop: float
    beats: int


def _runs(values: np.ndarray) -> list[tuple[int, int]]:
    change = np.flatnonzero(np.any(np.diff(values, axis=0) != 0, axis=1)) + 1
    edges = np.concatenate([[0], change, [len(values)]])
    return [(int(a), int(b)) for a, b in itertools.pairwise(edges)]


def segment_session(
    data: dict, robot: RobotParams, design: IdentificationDesign
) -> list[IdentificationSegment]:
    """Find the experiments in a session: runs of one constant single-fin command followed by a
    run with both fins still. ``beat_time`` locates the beat boundaries."""
    t = np.asarray(data["t"], dtype=float)
    cmd = np.column_stack([data["gamma_AR"], data["gamma_AL"], data["zeta"]])
    if not np.all(np.isfinite(cmd)):
        raise ValueError("segment_session: commands must be finite")
    still = (cmd[:, 0] == 0) & (cmd[:, 1] == 0)
    cmd = np.where(still[:, None], 0.0, cmd)  # a still command's zeta is irrelevant
    beat_time = np.asarray(data.get("beat_time", np.full(len(t), np.nan)), dtype=float)
    runs = _runs(cmd)
    out = []
    period = robot.period
    for j, (a, b) in enumerate(runs):
        gR, gL, zeta = cmd[a]
        if (gR > 0) == (gL > 0):
            continue  # still, or both fins active: not a single-fin experiment
        t_start = t[a] - (beat_time[a] if math.isfinite(beat_time[a]) else 0.0)
        t_stop = t[b] if b < len(t) else t[-1] + float(np.median(np.diff(t)))
        whole = math.floor((t_stop - t_start) / period + 1e-6)
        n_avg = whole - design.settle_beats - 1  # the last beat before the stop is left out
        if n_avg < 1:
            continue
        t0 = t_start + design.settle_beats * period
        t1 = t0 + n_avg * period
        i0, i1 = np.searchsorted(t, [t0 - 1e-9, t1 - 1e-9])
        coast = coast_all = slice(0, 0)
        if j + 1 < len(runs):
            c0, c1 = runs[j + 1]
            if still[c0]:
                s0, s1 = np.searchsorted(t, [t[c0] + design.coast_skip, t[c1 - 1] - design.coast_end_margin])
                coast = slice(int(s0), int(max(s0, s1)))
                coast_all = slice(int(c0), int(c1))
        side = "right" if gR > 0 else "left"
        amplitude = float(gR if gR > 0 else gL)
        turning = slice(int(i0), int(i1))
        out.append(IdentificationSegment(side, amplitude, float(zeta), turning, coast, coast_all,
                                         float(t_start), float(t_stop), whole))  # fmt: skip
    return out
