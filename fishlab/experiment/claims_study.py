"""Notebook 06's claims decided with their uncertainty: both seed blocks, the loop ablation, the
tie-break band and the averaged design model on the same rule, in one sweep (docs/design.md,
decision 16).

:func:`run_claims_study` takes block A's experiment (run in-process, its trials draw Figs. 4-8)
and runs through one :func:`fishlab.experiment.sweep.run_sweep` (one dask cluster; cached in
``<results>/sweeps/nb06_claims/``):

* **block B**, the second, disjoint block of seeds (``[claims]`` of ``data/experiment.toml``), both
  controllers, the default loop;
* **the loop ablation's rows** (:func:`fishlab.experiment.ablation.ablation_cases`) on block A's
  seeds, its default row being block A itself;
* **the tie-break band** of the allocation (decision 8, ``[tie_break]`` of
  ``data/allocation.toml``): backstepping on block A's seeds with each band of
  :data:`TIE_BREAK_BANDS` (the PID has no allocation: its trials are block A's);
* **the averaged design model as the plant** (``plant="averaged"``), with the controller's scaling
  and with K = 1, on block A's seeds.

Every comparison is decided by :func:`fishlab.experiment.uncertainty.decide_claims` (paired
bootstrap CIs, three statuses); block A's and block B's statuses are compared, and the paper's
5-trial design is reported as :func:`~fishlab.experiment.uncertainty.block_probabilities`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from fishlab.control import Backstepping
from fishlab.control.allocation import AllocationSettings
from fishlab.experiment.ablation import CACHE_NAME, AblationCase, AblationRow, ablation_row
from fishlab.experiment.simulation import CONTROLLERS, Experiment, resolve_scaling, run_trial
from fishlab.experiment.sweep import TrialSpec, default_cache_dir, run_sweep, trial_row
from fishlab.experiment.uncertainty import (
    BlockProbabilities,
    block_agreement,
    block_probabilities,
    decide_claims,
)
from fishlab.metrics import pinned_fraction
from fishlab.params import RobotParams
from fishlab.settings import ClaimsSettings, ExperimentConfig

__all__ = [
    "TIE_BREAK_BANDS",
    "DESIGN_SCALINGS",
    "BandRow",
    "ClaimsStudy",
    "band_label",
    "tie_break_overrides",
    "experiment_rows",
    "run_claims_study",
    "ModelResolution",
    "model_resolution",
    "trial_pinned_fraction",
]

#: The tie-break bands of the sensitivity sweep: ``rel_tol`` of ``J <= (1 + rel_tol) J_min +
#: abs_tol`` (``abs_tol`` as in the file); None: no tie-break (``rel_tol = abs_tol = 0``).
TIE_BREAK_BANDS: tuple[float | None, ...] = (None, 0.001, 0.01, 0.05, 0.1)
#: The controller's scalings of the averaged-design-model rows (the plant is then the averaged
#: model (10) with that scaling): ``{label: TrialSpec.scaling}``.
DESIGN_SCALINGS = {"averaged model as plant": "identified", "averaged model as plant, K = 1": "unit"}


def band_label(band: float | None) -> str:
    """``"no tie-break"`` or e.g. ``"band 1.05"`` (``J <= 1.05 J_min + abs_tol``)."""
    return "no tie-break" if band is None else f"band {1.0 + band:g}"


def tie_break_overrides(band: float | None, settings: AllocationSettings | None = None) -> dict[str, float]:
    """``TrialSpec.allocation`` for ``band`` (:data:`TIE_BREAK_BANDS`): ``{}`` for the file's own
    band (so its trials are the default trials), both tolerances 0 for None (no tie-break), else
    ``{"tie_break.rel_tol": band}``."""
    s = AllocationSettings.default() if settings is None else settings
    if band is None:
        return {"tie_break.rel_tol": 0.0, "tie_break.abs_tol": 0.0}
    if isinstance(band, bool) or not isinstance(band, int | float) or not math.isfinite(band) or band < 0:
        raise ValueError(f"tie_break_overrides: band must be None or a number >= 0, got {band!r}")
    return {} if float(band) == s.tie_rel_tol else {"tie_break.rel_tol": float(band)}


def trial_pinned_fraction(trial) -> float:
    """The fraction of ``trial``'s control steps with one fin at the amplitude bound and the other
    at 0 (:func:`fishlab.metrics.pinned_fraction`, the ``[metrics] bound_tolerance`` of
    ``data/experiment.toml``): the PID's saturated turn."""
    robot = trial.info.get("robot") or RobotParams.paper()
    tol = trial.info.get("bound_tolerance", ExperimentConfig.default().bound_tolerance)
    return pinned_fraction(trial.commands[:, 0], trial.commands[:, 1], robot.amplitude_max, tol)


def experiment_rows(experiment: Experiment) -> dict[str, list[dict]]:
    """``{controller: [row per trial]}`` of an in-process :class:`Experiment`, in the layout of the
    sweep's rows (:func:`fishlab.experiment.sweep.trial_row`, with the spec a sweep would use:
    backstepping with the trial's scaling kind, the PID with ``"unit"``)."""
    out = {}
    for name in CONTROLLERS:
        rows = []
        for tr in experiment.trials[name]:
            kind = tr.info.get("scaling_kind", "identified")
            scaling = "unit" if name == "pid" or kind == "unit" else kind
            rows.append(trial_row(TrialSpec(name, int(tr.seed), duration=tr.duration, scaling=scaling), tr))
        out[name] = rows
    return out


@dataclass(frozen=True)
class BandRow:
    """Backstepping with one tie-break band, against block A's PID.

    Attributes
    ----------
    band : float or None
        ``rel_tol`` (None: no tie-break).
    label : str
    overrides : dict
        The trials' ``TrialSpec.allocation``.
    default : bool
        The file's own band (its trials are block A's).
    rows : list of dict
        Backstepping's rows, one per seed of block A.
    pid_rows : list of dict
        Block A's PID rows (the same seeds).
    decisions : dict
        ``{claim key: ClaimDecision}`` against block A's PID.
    """

    band: float | None
    label: str
    overrides: dict
    default: bool
    rows: list
    pid_rows: list
    decisions: dict

    def mean(self, key: str) -> float:
        """Backstepping's mean of row key ``key`` over the seeds."""
        return float(np.mean([r[key] for r in self.rows]))


@dataclass(frozen=True)
class ClaimsStudy:
    """The result of :func:`run_claims_study`.

    Attributes
    ----------
    settings : ClaimsSettings
    seeds_a, seeds_b : tuple of int
    block_a, block_b : dict
        ``{controller: [row per seed]}``.
    decisions_a, decisions_b : dict
        ``{claim key: ClaimDecision}`` of each block.
    agreement : dict
        ``{claim key: whether the blocks' statuses agree}``.
    probabilities_a, probabilities_b : BlockProbabilities
        The paper's 5-trial design on each block.
    ablation : list of AblationRow
    bands : list of BandRow
    design : dict
        ``{label of DESIGN_SCALINGS: {"rows": {controller: rows}, "decisions": {claim: ClaimDecision}}}``.
    executed, cached : int
        Trials of the sweep run now / served from its cache.
    wall_time : float
        s, the sweep and the reductions.
    """

    settings: ClaimsSettings
    seeds_a: tuple
    seeds_b: tuple
    block_a: dict
    block_b: dict
    decisions_a: dict
    decisions_b: dict
    agreement: dict
    probabilities_a: BlockProbabilities
    probabilities_b: BlockProbabilities
    ablation: list
    bands: list
    design: dict
    executed: int
    cached: int
    wall_time: float

    @property
    def disagreements(self) -> list[str]:
        """The claims whose status differs between the blocks."""
        return [key for key, same in self.agreement.items() if not same]

    def ablation_row(self, key: str) -> AblationRow:
        """The ablation row of case ``key``."""
        for row in self.ablation:
            if row.case.key == key:
                return row
        raise KeyError(key)


def _paired(rows: Mapping[str, Sequence[Mapping]], seeds: Sequence[int], what: str) -> None:
    for name in CONTROLLERS:
        got = [int(r["seed"]) for r in rows[name]]
        if got != list(seeds):
            raise ValueError(f"run_claims_study: {what}'s {name} trials have seeds {got}, "
                             f"expected {list(seeds)}")  # fmt: skip


def run_claims_study(experiment: Experiment, cases: Sequence[AblationCase] = (),
                     bands: Sequence[float | None] = TIE_BREAK_BANDS, design: bool = True,
                     settings: ClaimsSettings | None = None, fast: bool = False,
                     duration: float | None = None, paper_trials: int | None = None, scheduler=None,
                     cache=None, progress: bool = True) -> ClaimsStudy:  # fmt: skip
    """Decide every claim on both blocks, the ablation ``cases``, the tie-break ``bands`` and (with
    ``design``) the averaged design model (module docstring).

    Parameters
    ----------
    experiment : Experiment
        Block A: both controllers on ``settings.seeds("A", fast)`` (``compare(trials=n,
        seed=seeds[0])``), the default loop, identified scaling.
    cases : sequence of AblationCase
        The ablation's rows; a ``"default"`` row is block A.
    bands : sequence of float or None
        :data:`TIE_BREAK_BANDS` by default; empty: no band sweep.
    settings : ClaimsSettings, optional
        Default ``[claims]`` of ``data/experiment.toml``.
    fast : bool
        ``trials_fast`` seeds per block (``FISHLAB_FAST=1``).
    duration : float, optional
        s per trial of the sweep; None: the reference's (must match block A's trials).
    paper_trials : int, optional
        The paper's block size for :func:`block_probabilities`; default ``[experiment] trials`` (5),
        at most the block's size.
    scheduler, cache, progress
        As :func:`fishlab.experiment.sweep.run_sweep` (the cache defaults to
        ``<results>/sweeps/nb06_claims/``).
    """
    tic = time.perf_counter()
    settings = ClaimsSettings.default() if settings is None else settings
    cfg = ExperimentConfig.default()
    t_s = cfg.control_period
    seeds_a, seeds_b = settings.seeds("A", fast), settings.seeds("B", fast)
    block_a = experiment_rows(experiment)
    _paired(block_a, seeds_a, "block A")
    dur = cfg.duration if duration is None else float(duration)
    if any(r["duration"] != dur for rows in block_a.values() for r in rows):
        raise ValueError(f"run_claims_study: block A's trials must be {dur:g} s long")
    spec_duration = duration

    def specs_of(scaling_bs, scaling_pid, seeds, **fields):
        scalings = {"backstepping": scaling_bs, "pid": scaling_pid}
        return {name: [TrialSpec(name, s, duration=spec_duration, scaling=scalings[name], **fields)
                       for s in seeds] for name in CONTROLLERS}  # fmt: skip

    plan: dict[str, dict[str, list[TrialSpec]]] = {"block_b": specs_of("identified", "unit", seeds_b)}
    for case in cases:
        if case.key != "default":
            plan[f"case:{case.key}"] = case.specs(seeds_a, spec_duration)
    band_overrides = [tie_break_overrides(b) for b in bands]
    for band, overrides in zip(bands, band_overrides, strict=True):
        if overrides:
            plan[f"band:{band}"] = {"backstepping": [TrialSpec("backstepping", s, duration=spec_duration,
                                                               allocation=overrides) for s in seeds_a]}
    if design:
        for label, scaling in DESIGN_SCALINGS.items():  # the averaged plant is built with the scaling
            plan[f"design:{label}"] = specs_of(scaling, scaling, seeds_a, plant="averaged")
    todo = [s for group in plan.values() for specs in group.values() for s in specs]
    folder = default_cache_dir(CACHE_NAME) if cache is None else cache
    got = run_sweep(todo, scheduler=scheduler, cache=folder, progress=progress, name=CACHE_NAME)
    by_spec = dict(zip(todo, got, strict=True))

    def rows_of(name):
        return {c: [by_spec[s] for s in specs] for c, specs in plan[name].items()}

    block_b = rows_of("block_b")
    decisions_a = decide_claims(block_a["backstepping"], block_a["pid"], t_s, settings)
    decisions_b = decide_claims(block_b["backstepping"], block_b["pid"], t_s, settings)
    size = min(int(cfg.trials) if paper_trials is None else int(paper_trials), len(seeds_a))
    probabilities = [block_probabilities(b["backstepping"], b["pid"], t_s, size, settings)
                     for b in (block_a, block_b)]  # fmt: skip
    ablation = [ablation_row(case, block_a if case.key == "default" else rows_of(f"case:{case.key}"), t_s,
                             settings) for case in cases]  # fmt: skip
    band_rows = []
    for band, overrides in zip(bands, band_overrides, strict=True):
        bs = rows_of(f"band:{band}")["backstepping"] if overrides else block_a["backstepping"]
        band_rows.append(BandRow(band, band_label(band), overrides, not overrides, bs, block_a["pid"],
                                 decide_claims(bs, block_a["pid"], t_s, settings)))  # fmt: skip
    design_out = {}
    if design:
        for label in DESIGN_SCALINGS:
            rows = rows_of(f"design:{label}")
            decisions = decide_claims(rows["backstepping"], rows["pid"], t_s, settings)
            design_out[label] = {"rows": rows, "decisions": decisions}
    agreement = block_agreement(decisions_a, decisions_b)
    return ClaimsStudy(settings, seeds_a, seeds_b, block_a, block_b, decisions_a, decisions_b, agreement,
                       probabilities[0], probabilities[1], ablation, band_rows, design_out, got.executed,
                       got.cached, time.perf_counter() - tic)  # fmt: skip



# --- how wide a band of costs the model cannot resolve (the default band's decision) -------------------
@dataclass(frozen=True)
class ModelResolution:
    """The band of costs (39) the averaged model cannot resolve, per control step.

    At a step the allocation's minimiser has the model's inputs ``u`` for the target ``v``: the
    residual ``r = u - v`` and the cost ``J = sum_k Q_k r_k^2``. The plant's inputs differ from the
    model's by a relative error ``eps_k`` per component (the held-out accuracy of the scaled
    averaged model), which moves the weighted input error ``sqrt(J)`` by about
    ``delta = sqrt(sum_k Q_k (eps_k u_k)^2)``. A solution whose cost is ``(1 + b) J`` has a weighted
    input error larger by ``(sqrt(1 + b) - 1) sqrt(J)``; the model ranks it below the minimiser
    only where that exceeds ``delta``, i.e. for ``b > b* = (1 + delta / sqrt(J))^2 - 1``.

    Attributes
    ----------
    epsilon : dict
        ``{"surge", "sway", "yaw": relative error}`` used (``sqrt(1 - R^2)`` of the held-out fit
        of ``K_fx``, ``K_fy``; the yaw's is 0, i.e. left out, see :func:`model_resolution`).
    bands : ndarray
        ``b*`` per control step (inf where ``J = 0``).
    seeds : tuple of int
    source : str
        The scaling file whose statistics gave ``epsilon``.
    """

    epsilon: dict
    bands: np.ndarray
    seeds: tuple
    source: str

    def share_at_least(self, band: float) -> float:
        """The fraction of the steps whose ``b*`` is at least ``band``."""
        return float(np.mean(self.bands >= band))

    def quantile(self, q: float) -> float:
        """The ``q`` quantile of ``b*`` over the steps."""
        return float(np.quantile(self.bands, q))


def model_resolution(seeds: Sequence[int], duration: float | None = None) -> ModelResolution:
    """:class:`ModelResolution` of backstepping's allocations on ``seeds`` (the default loop, the
    controller's identified scaling, no tie-break: each step's minimiser of (39); ``duration`` s,
    default the reference's).

    ``eps`` of the surge and sway inputs is ``sqrt(1 - R^2)`` of the held-out fit of ``K_fx`` and
    ``K_fy`` (``[statistics_heldout]`` of the controller's scaling file, notebook 02): the RMS error
    of the scaled averaged force (11)-(12) on patterns it was not fitted to, relative to the
    force's spread. The yaw input uses the printed moment (13) (decision 12); its error on the
    plant is larger still (the plant's moment is 0.01 to 3.3 times (13)), and it is left out
    (``eps = 0``), so ``b*`` is a lower bound of the band the model cannot resolve.
    """
    from fishlab.scaling import SCALING_FILE, heldout_r2

    r2 = heldout_r2(SCALING_FILE)
    eps = {"surge": math.sqrt(max(0.0, 1.0 - r2["K_fx"])), "sway": math.sqrt(max(0.0, 1.0 - r2["K_fy"])),
           "yaw": 0.0}  # fmt: skip
    e = np.array([eps["surge"], eps["sway"], eps["yaw"]])
    off = AllocationSettings.default().with_overrides({"tie_break.rel_tol": 0.0, "tie_break.abs_tol": 0.0})
    q = off.weights
    scaling, _ = resolve_scaling("identified")
    bands = []
    t_s = ExperimentConfig.default().control_period
    for seed in seeds:
        ctrl = Backstepping(RobotParams.paper(), scaling=scaling, sample_time=t_s,
                            allocation_options={"settings": off})  # fmt: skip
        run_trial(ctrl, seed=int(seed), duration=duration)
        for rec in ctrl.history:
            u, v = np.asarray(rec.u), np.asarray(rec.v)
            j = float(np.sum(q * (u - v) ** 2))
            delta = float(np.sqrt(np.sum(q * (e * u) ** 2)))
            bands.append(math.inf if j == 0.0 else (1.0 + delta / math.sqrt(j)) ** 2 - 1.0)
    return ModelResolution(eps, np.array(bands), tuple(int(s) for s in seeds), str(SCALING_FILE))

