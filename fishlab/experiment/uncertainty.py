"""The claims of section IV-B decided with their uncertainty (docs/design.md, decision 16).

The paper decides each claim on five trials per controller by comparing means. Here a claim is
decided on a block of ``N`` seeds (``[claims]`` of ``data/experiment.toml``,
:class:`fishlab.settings.ClaimsSettings`; trial ``i`` of both controllers uses the same seed, so the
trials are paired) by a bootstrap confidence interval of the quantity the claim is about:

========================  ===========================================================  ========
claim                     per-seed quantity ``d_i`` whose mean's CI decides it          side
========================  ===========================================================  ========
position_score            ``bs_i - pid_i`` (m)                                          < 0
orientation_score         ``bs_i - r pid_i``, ``r`` = SIGNIFICANT_RATIO = 0.5 (deg)      <= 0
steady_state              ``bs_i - pid_i`` (deg) and ``bs_i - 6.75 deg`` (the bound)     < 0, <= 0
effort                    ``bs_i - pid_i`` (rad s)                                      < 0
solve_time                ``bs_i - t_s`` (s; the median step time of each trial)       < 0
heading_steps             ``bs_i - pid_i`` (deg; the error averaged over t >= 150 s)    < 0
========================  ===========================================================  ========

``bs_i``, ``pid_i`` are the per-trial numbers of :data:`fishlab.experiment.claims.CLAIM_ROW_KEYS`.
The "significantly outperforms" criterion ``mean(bs) <= r mean(pid)`` is the same statement as
``mean(bs - r pid) <= 0``, a linear contrast of the paired trials: its mean is a plain average,
so the bootstrap interval is as well behaved as the difference's (a ratio of means would be
skewed and undefined when PID's mean nears 0), and its unit is the claim's (deg).

**The interval.** :func:`scipy.stats.bootstrap` with ``paired=True`` (the seeds are resampled
with replacement, both controllers' trials of a seed together; one-sample for the contrasts
against a bound), the bias-corrected and accelerated (BCa) method, ``resamples`` resamples
(9999) at ``confidence`` (0.95), its generator seeded with ``bootstrap_seed``: the same numbers
give the same interval, bit for bit. Every interval uses a generator of its own, built from
``bootstrap_seed``, so an interval does not depend on which others were computed before it.
When every ``d_i`` is the same number the interval is that number (the bootstrap has nothing to
resample).

**Three statuses.** ``"reproduced"`` when the whole interval lies on the claim's side,
``"not reproduced"`` when it lies wholly on the other side, ``"inconclusive"`` when it straddles
the boundary. Steady state has two parts (below PID and within the bound); its status is their
three-valued conjunction: not reproduced if either part is, reproduced if both are, inconclusive
otherwise. A claim whose numbers are not finite (heading steps on trials shorter than 150 s) is
not reproduced, as the point rule (:func:`fishlab.experiment.claims.claim_holds`) says.

**The paper's design.** :func:`block_probabilities` applies the paper's point rule
(:func:`~fishlab.experiment.claims.claim_holds` on the means) to every block of ``size`` seeds
(the paper's 5) drawn without replacement from the ``N`` seeds, by exact enumeration of the
``C(N, size)`` combinations (a seeded Monte Carlo of :data:`MONTE_CARLO_DRAWS` blocks when there
are more than :data:`MAX_ENUMERATION` combinations), and gives the fraction of blocks with each
status: the probability that a random 5-trial experiment like the paper's reports it.
"""

from __future__ import annotations

import inspect
import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from scipy import stats

from fishlab.experiment.claims import (
    ABOUT_TOLERANCE,
    CLAIM_ROW_KEYS,
    PAPER_STEADY_STATE_DEG,
    SIGNIFICANT_RATIO,
    claim_holds,
)
from fishlab.settings import ClaimsSettings

__all__ = [
    "REPRODUCED",
    "NOT_REPRODUCED",
    "INCONCLUSIVE",
    "STATUSES",
    "BOOTSTRAP_METHOD",
    "MAX_ENUMERATION",
    "MONTE_CARLO_DRAWS",
    "STEADY_STATE_BOUND_DEG",
    "UNITS",
    "Interval",
    "ClaimDecision",
    "BlockProbabilities",
    "status_of_interval",
    "combine_statuses",
    "bootstrap_interval",
    "claim_arrays",
    "decide_claim",
    "decide_claims",
    "block_probabilities",
    "block_agreement",
]

REPRODUCED = "reproduced"
NOT_REPRODUCED = "not reproduced"
INCONCLUSIVE = "inconclusive"
#: The three statuses, in the order tables list them.
STATUSES = (REPRODUCED, INCONCLUSIVE, NOT_REPRODUCED)
#: :func:`scipy.stats.bootstrap`'s method.
BOOTSTRAP_METHOD = "BCa"
#: :func:`block_probabilities` enumerates every block up to this many combinations.
MAX_ENUMERATION = 1_000_000
#: Blocks drawn by :func:`block_probabilities` beyond :data:`MAX_ENUMERATION` combinations.
MONTE_CARLO_DRAWS = 200_000
#: "about 4.5 deg": at most ``(1 + ABOUT_TOLERANCE) x 4.5 = 6.75 deg`` (deg).
STEADY_STATE_BOUND_DEG = (1.0 + ABOUT_TOLERANCE) * PAPER_STEADY_STATE_DEG
#: The unit of each claim's per-trial number.
UNITS = {"position_score": "m", "orientation_score": "deg", "steady_state": "deg", "effort": "rad s",
         "solve_time": "s", "heading_steps": "deg"}  # fmt: skip
# scipy >= 1.15 takes the generator as ``rng``, older releases as ``random_state``
_RNG_KEYWORD = "rng" if "rng" in inspect.signature(stats.bootstrap).parameters else "random_state"


@dataclass(frozen=True)
class Interval:
    """The confidence interval of one contrast of a claim.

    Attributes
    ----------
    label : str
        The per-seed quantity, e.g. ``"backstepping - PID"``, ``"backstepping - 0.5 x PID"``,
        ``"backstepping - 6.75 deg"``.
    unit : str
    estimate : float
        Its mean over the seeds.
    low, high : float
        The interval (NaN when the numbers are not finite).
    strict : bool
        The claim's side is ``< 0`` (True) or ``<= 0`` (False).
    status : str
        One of :data:`STATUSES` (:func:`status_of_interval`).
    """

    label: str
    unit: str
    estimate: float
    low: float
    high: float
    strict: bool
    status: str

    def text(self, fmt: str = ".3g") -> str:
        """E.g. ``"backstepping - PID: -0.19 [-0.25, -0.13] m"``."""
        return f"{self.label}: {self.estimate:{fmt}} [{self.low:{fmt}}, {self.high:{fmt}}] {self.unit}"


@dataclass(frozen=True)
class ClaimDecision:
    """One claim decided on one block of paired trials.

    Attributes
    ----------
    key : str
        A key of :data:`fishlab.experiment.claims.CLAIM_ROW_KEYS`.
    n : int
        Seeds (trials per controller).
    seeds : tuple of int
        The seeds (empty when the rows carry none).
    unit : str
    backstepping_mean, backstepping_sd, pid_mean, pid_sd : float
        Mean and sample standard deviation (``ddof = 1``; NaN for one trial) over the trials.
    intervals : tuple of Interval
        One (two for steady state: against PID, against the bound).
    status : str
        One of :data:`STATUSES`.
    confidence : float
    resamples : int
    """

    key: str
    n: int
    seeds: tuple
    unit: str
    backstepping_mean: float
    backstepping_sd: float
    pid_mean: float
    pid_sd: float
    intervals: tuple
    status: str
    confidence: float
    resamples: int

    def interval_text(self, fmt: str = ".3g") -> str:
        """The intervals, ``"; "``-separated."""
        return "; ".join(iv.text(fmt) for iv in self.intervals)


def status_of_interval(low: float, high: float, strict: bool = True) -> str:
    """The status of a claim "the mean of ``d`` is below 0" (``< 0`` when ``strict``, else
    ``<= 0``) from the interval ``[low, high]`` of that mean: reproduced when the whole interval
    is on the claim's side, not reproduced when the whole interval is on the other side,
    inconclusive when it straddles 0. Non-finite bounds: not reproduced."""
    if not (math.isfinite(low) and math.isfinite(high)):
        return NOT_REPRODUCED
    if low > high:
        raise ValueError(f"status_of_interval: low = {low!r} > high = {high!r}")
    if (high < 0.0) if strict else (high <= 0.0):
        return REPRODUCED
    if (low >= 0.0) if strict else (low > 0.0):
        return NOT_REPRODUCED
    return INCONCLUSIVE


def combine_statuses(statuses: Sequence[str]) -> str:
    """The three-valued conjunction of the statuses of a claim's parts: not reproduced if any
    part is, reproduced if every part is, inconclusive otherwise."""
    statuses = list(statuses)
    if not statuses or any(s not in STATUSES for s in statuses):
        raise ValueError(f"combine_statuses: expected statuses of {STATUSES}, got {statuses!r}")
    if NOT_REPRODUCED in statuses:
        return NOT_REPRODUCED
    return REPRODUCED if all(s == REPRODUCED for s in statuses) else INCONCLUSIVE


def _settings(settings: ClaimsSettings | None) -> ClaimsSettings:
    settings = ClaimsSettings.default() if settings is None else settings
    if not isinstance(settings, ClaimsSettings):
        raise ValueError(f"expected a fishlab.settings.ClaimsSettings, got {type(settings).__name__}")
    return settings


def bootstrap_interval(samples: Sequence[np.ndarray], weights: Sequence[float],
                       settings: ClaimsSettings | None = None) -> tuple[float, float, float]:  # fmt: skip
    """``(estimate, low, high)`` of ``mean(sum_j weights[j] * samples[j])`` over the seeds.

    ``samples``: one or two arrays of the same length, paired by position (trial ``i`` of each
    is seed ``i``); a constant is subtracted by passing it as a sample of equal values (then the
    resampling is effectively one-sample). :func:`scipy.stats.bootstrap` with ``paired=True``,
    :data:`BOOTSTRAP_METHOD`, ``settings.resamples`` resamples at ``settings.confidence``, a
    generator ``numpy.random.default_rng(settings.bootstrap_seed)``. NaN when a value is not
    finite; the common value when all per-seed contrasts are equal.
    """
    settings = _settings(settings)
    arrays = [np.asarray(s, dtype=float) for s in samples]
    if not arrays or len(arrays) != len(weights) or any(a.ndim != 1 or a.shape != arrays[0].shape
                                                         for a in arrays):  # fmt: skip
        raise ValueError("bootstrap_interval: need 1-D samples of equal length, one weight each")
    n = arrays[0].size
    if n < 2:
        raise ValueError(f"bootstrap_interval: need at least 2 paired trials, got {n}")
    w = [float(x) for x in weights]
    d = sum(wj * a for wj, a in zip(w, arrays, strict=True))
    estimate = float(np.mean(d))
    if not np.all(np.isfinite(d)):
        return math.nan, math.nan, math.nan
    if np.ptp(d) == 0.0:
        return estimate, estimate, estimate

    def statistic(*xs, axis=-1):
        return np.mean(sum(wj * x for wj, x in zip(w, xs, strict=True)), axis=axis)

    res = stats.bootstrap(tuple(arrays), statistic, paired=True, vectorized=True,
                          n_resamples=settings.resamples, confidence_level=settings.confidence,
                          method=BOOTSTRAP_METHOD,
                          **{_RNG_KEYWORD: np.random.default_rng(settings.bootstrap_seed)})  # fmt: skip
    return estimate, float(res.confidence_interval.low), float(res.confidence_interval.high)


def _pairs(bs_rows: Sequence[Mapping], pid_rows: Sequence[Mapping]) -> tuple:
    if len(bs_rows) != len(pid_rows) or not bs_rows:
        raise ValueError(f"need the same number (>= 1) of backstepping and PID trials, got "
                         f"{len(bs_rows)} and {len(pid_rows)}")  # fmt: skip
    seeds = []
    for i, (a, b) in enumerate(zip(bs_rows, pid_rows, strict=True)):
        if ("seed" in a) != ("seed" in b) or a.get("seed") != b.get("seed"):
            raise ValueError(f"trial {i}: backstepping seed {a.get('seed')!r} and PID seed {b.get('seed')!r} "
                             "differ; the trials must be paired by seed")  # fmt: skip
        if a.get("error") or b.get("error"):
            raise ValueError(f"trial {i} (seed {a.get('seed')!r}) raised: {a.get('error') or b.get('error')}")
        if "seed" in a:
            seeds.append(int(a["seed"]))
    return tuple(seeds)


def claim_arrays(bs_rows: Sequence[Mapping],
                 pid_rows: Sequence[Mapping]) -> dict[str, tuple[np.ndarray, np.ndarray]]:  # fmt: skip
    """``{claim key: (backstepping values, PID values)}`` per trial, from rows holding the keys of
    :data:`~fishlab.experiment.claims.CLAIM_ROW_KEYS` (sweep rows, or
    :func:`~fishlab.experiment.claims.claim_row` with a ``seed``); trial ``i`` of both lists must
    have the same seed."""
    _pairs(bs_rows, pid_rows)
    return {key: (np.array([float(r[col]) for r in bs_rows]), np.array([float(r[col]) for r in pid_rows]))
            for key, col in CLAIM_ROW_KEYS.items()}  # fmt: skip


def _contrasts(key: str, t_s: float) -> list[tuple[str, tuple[float, float], float, bool]]:
    """``[(label, (weight of bs, weight of PID), constant subtracted, strict)]`` of claim ``key``."""
    if key == "orientation_score":
        return [(f"backstepping - {SIGNIFICANT_RATIO:g} x PID", (1.0, -SIGNIFICANT_RATIO), 0.0, False)]
    if key == "steady_state":
        return [("backstepping - PID", (1.0, -1.0), 0.0, True),
                (f"backstepping - {STEADY_STATE_BOUND_DEG:g} deg", (1.0, 0.0), STEADY_STATE_BOUND_DEG, False)]
    if key == "solve_time":
        return [(f"backstepping - t_s ({t_s:g} s)", (1.0, 0.0), t_s, True)]
    if key not in CLAIM_ROW_KEYS:
        raise ValueError(f"unknown claim {key!r} (claims: {', '.join(CLAIM_ROW_KEYS)})")
    return [("backstepping - PID", (1.0, -1.0), 0.0, True)]


def _sd(x: np.ndarray) -> float:
    return float(np.std(x, ddof=1)) if x.size > 1 else math.nan


def decide_claim(key: str, bs: Sequence[float], pid: Sequence[float], t_s: float,
                 settings: ClaimsSettings | None = None,
                 seeds: Sequence[int] = ()) -> ClaimDecision:  # fmt: skip
    """Claim ``key`` decided on the paired per-trial numbers ``bs``, ``pid`` (units of
    :data:`UNITS`; ``t_s`` in s for the solve-time claim): the intervals of the module
    docstring's table and the status they give."""
    settings = _settings(settings)
    bs, pid = np.asarray(bs, dtype=float), np.asarray(pid, dtype=float)
    if bs.shape != pid.shape or bs.ndim != 1:
        raise ValueError(f"decide_claim: bs and pid must be paired 1-D arrays, got {bs.shape} and "
                         f"{pid.shape}")  # fmt: skip
    intervals = []
    for label, (w_bs, w_pid), constant, strict in _contrasts(key, t_s):
        samples, weights = [bs], [w_bs]
        if w_pid:
            samples, weights = [bs, pid], [w_bs, w_pid]
        shifted = [s - constant if j == 0 else s for j, s in enumerate(samples)]
        est, low, high = bootstrap_interval(shifted, weights, settings)
        status = status_of_interval(low, high, strict)
        intervals.append(Interval(label, UNITS[key], est, low, high, strict, status))
    return ClaimDecision(key, int(bs.size), tuple(int(s) for s in seeds), UNITS[key], float(np.mean(bs)),
                         _sd(bs), float(np.mean(pid)), _sd(pid), tuple(intervals),
                         combine_statuses([iv.status for iv in intervals]), settings.confidence,
                         settings.resamples)  # fmt: skip


def decide_claims(bs_rows: Sequence[Mapping], pid_rows: Sequence[Mapping], t_s: float,
                  settings: ClaimsSettings | None = None) -> dict[str, ClaimDecision]:  # fmt: skip
    """Every claim of :data:`~fishlab.experiment.claims.CLAIM_ROW_KEYS` decided on one block of
    paired rows (:func:`claim_arrays`), ``{claim key: ClaimDecision}``."""
    seeds = _pairs(bs_rows, pid_rows)
    arrays = claim_arrays(bs_rows, pid_rows)
    return {key: decide_claim(key, bs, pid, t_s, settings, seeds) for key, (bs, pid) in arrays.items()}


@dataclass(frozen=True)
class BlockProbabilities:
    """What a random block of ``size`` of the ``n`` seeds gives under the paper's point rule.

    Attributes
    ----------
    size, n : int
    blocks : int
        Blocks evaluated (``C(n, size)`` when enumerated).
    method : str
        ``"exact enumeration"`` or ``"Monte Carlo (seed S)"``.
    probabilities : dict
        ``{claim key: {status: fraction of the blocks}}`` over :data:`STATUSES` (the point rule
        gives no inconclusive status: its fraction is 0).
    """

    size: int
    n: int
    blocks: int
    method: str
    probabilities: dict

    def reproduced(self, key: str) -> float:
        """The probability that a random block reproduces claim ``key``."""
        return self.probabilities[key][REPRODUCED]


def block_probabilities(bs_rows: Sequence[Mapping], pid_rows: Sequence[Mapping], t_s: float,
                        size: int, settings: ClaimsSettings | None = None) -> BlockProbabilities:  # fmt: skip
    """The paper's design on these trials (module docstring): for every block of ``size`` of the
    paired trials (seeds drawn without replacement), the point rule
    :func:`~fishlab.experiment.claims.claim_holds` on the block's means."""
    settings = _settings(settings)
    arrays = claim_arrays(bs_rows, pid_rows)
    n = len(bs_rows)
    if isinstance(size, bool) or not isinstance(size, int | np.integer) or not 1 <= size <= n:
        raise ValueError(f"block_probabilities: size must be a whole number in [1, {n}], got {size!r}")
    total = math.comb(n, int(size))
    if total <= MAX_ENUMERATION:
        index = np.array(list(itertools.combinations(range(n), int(size))), dtype=np.intp)
        method = "exact enumeration"
    else:
        rng = np.random.default_rng(settings.bootstrap_seed)
        index = np.array([rng.choice(n, size=int(size), replace=False) for _ in range(MONTE_CARLO_DRAWS)])
        method = f"Monte Carlo (seed {settings.bootstrap_seed})"
    out = {}
    for key, (bs, pid) in arrays.items():
        mb, mp = bs[index].mean(axis=1), pid[index].mean(axis=1)
        holds = np.array([claim_holds(key, float(a), float(b), t_s) for a, b in zip(mb, mp, strict=True)])
        p = float(holds.mean())
        out[key] = {REPRODUCED: p, INCONCLUSIVE: 0.0, NOT_REPRODUCED: 1.0 - p}
    return BlockProbabilities(int(size), n, len(index), method, out)


def block_agreement(a: Mapping[str, ClaimDecision], b: Mapping[str, ClaimDecision]) -> dict[str, bool]:
    """``{claim key: whether blocks a and b give the same status}`` (the keys both decided)."""
    return {key: a[key].status == b[key].status for key in a if key in b}
