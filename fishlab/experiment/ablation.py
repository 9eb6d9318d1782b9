"""Ablation of the closed loop's fidelity choices (docs/design.md, decisions 7 and 9; notebook 06).

The default loop (``[loop]`` of ``data/experiment.toml``) departs from the earlier one
(:meth:`fishlab.settings.LoopOptions.paper_literal`) in four changes (:data:`CHANGES`):

* **beat-averaged feedback** — the controllers see the velocity averaged over the last beat;
* **beat-synchronous sampling** — samples at beat starts, with the default's latency, each command
  restarting the fin beat when it arrives (the firmware's rule);
* **tank walls** — the plant keeps the body inside the 2.3 m x 1.2 m area;
* **servo model** — the fins are driven by rate-limited servos.

:func:`ablation_cases` lists the rows: the earlier loop, each change alone applied to it, all
changes (the default), the default with each change removed, and the sensitivity rows of the
default, one line each in :data:`SENSITIVITY` (the paper's 0.35 s solve time as latency, on
arrival; the next-beat rule, under which any latency in (0, T_p) delays every command by one beat,
with the default latency and with 0.35 s; servos at
4.8 V; the pose at the beat boundary instead of the beat-averaged pose; K = 1 instead of the
identified scaling; every identified function as fitted, Table I's ``K_m`` included, instead of
the validated ones of decision 12). A new sensitivity row is one more :class:`Sensitivity` line.

:func:`run_ablation` runs both controllers on each row on the same seeds (the claims' block A,
``[claims]`` of ``data/experiment.toml``) through :func:`fishlab.experiment.sweep.run_sweep` (so
the workers of a dask cluster share the trials; cached), and :func:`ablation_row` reduces a row's
trials: the means and sample standard deviations over the trials of every metric, the means the
paper's point rule compares (:func:`fishlab.experiment.claims.claim_values_from_rows`), each
claim decided with its uncertainty (:func:`fishlab.experiment.uncertainty.decide_claims`, the rule
of the claims table) and the share of the time the robot's centre is outside the tank.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from fishlab.experiment.claims import PAPER_SOLVE_TIME_S, claim_values_from_rows
from fishlab.experiment.simulation import CONTROLLERS
from fishlab.experiment.sweep import TrialSpec, default_cache_dir, loop_overrides, run_sweep
from fishlab.experiment.uncertainty import decide_claims
from fishlab.metrics import EXTRA_METRIC_KEYS, METRIC_KEYS
from fishlab.settings import ClaimsSettings, ExperimentConfig, LoopOptions

__all__ = [
    "CHANGES",
    "KINDS",
    "SENSITIVITY",
    "LOW_SERVO_VOLTAGE",
    "CACHE_NAME",
    "Sensitivity",
    "AblationCase",
    "AblationRow",
    "ablation_cases",
    "ablation_row",
    "run_ablation",
    "ablation_table_rows",
]

#: ``{key: (label, LoopOptions fields it sets)}``: the four changes from the earlier loop.
CHANGES: dict[str, tuple[str, tuple[str, ...]]] = {
    "feedback": ("beat-averaged feedback", ("feedback",)),
    "sampling": ("beat-synchronous sampling", ("sampling", "latency_s", "command_effect")),
    "walls": ("tank walls", ("walls",)),
    "servo": ("servo model", ("servo_model",)),
}
#: The kinds of :class:`AblationCase`, in table order.
KINDS = ("earlier", "single", "default", "without", "sensitivity")
#: The servo supply voltage of the sensitivity row (V): the bottom of the rated range.
LOW_SERVO_VOLTAGE = 4.8
#: The sweep's cache: ``<results>/sweeps/nb06_claims/`` (shared with the claims study).
CACHE_NAME = "nb06_claims"
#: The row keys whose means and standard deviations a row keeps (:meth:`Trial.metrics`).
_METRICS = (*METRIC_KEYS, *EXTRA_METRIC_KEYS)


@dataclass(frozen=True)
class Sensitivity:
    """One sensitivity row of the default loop.

    Attributes
    ----------
    key, label : str
    loop : mapping
        :class:`LoopOptions` fields changed from the default loop (``{}``: none).
    scaling : str
        The backstepping controller's scaling (``"identified"``, ``"fitted"``, ``"unit"``).
    servo_voltage : float
        V; NaN: the file's (``data/plant.toml``).
    """

    key: str
    label: str
    loop: Mapping = field(default_factory=dict)
    scaling: str = "identified"
    servo_voltage: float = math.nan


#: The sensitivity rows of the default loop, one line each (a new row: one more line).
SENSITIVITY: tuple[Sensitivity, ...] = (
    Sensitivity("paper_latency", f"default loop, latency {PAPER_SOLVE_TIME_S:g} s (the paper's solve time)",
                {"latency_s": PAPER_SOLVE_TIME_S}),
    Sensitivity("next_beat", "default loop, next-beat rule (each command waits for the next beat start)",
                {"command_effect": "next_beat"}),
    Sensitivity("paper_latency_next_beat", f"default loop, latency {PAPER_SOLVE_TIME_S:g} s, next-beat rule "
                "(the earlier loop's timing)",
                {"latency_s": PAPER_SOLVE_TIME_S, "command_effect": "next_beat"}),
    Sensitivity("servo_4v8", f"default loop, servos at {LOW_SERVO_VOLTAGE:g} V",
                servo_voltage=LOW_SERVO_VOLTAGE),
    Sensitivity("boundary_pose", "default loop, pose at the beat boundary (velocities averaged)",
                {"feedback": "beat_average_velocity"}),
    Sensitivity("unit_scaling", "default loop, backstepping with K = 1", scaling="unit"),
    Sensitivity("fitted_scaling", "default loop, backstepping with every identified function (K_m as fitted)",
                scaling="fitted"),
)  # fmt: skip


@dataclass(frozen=True)
class AblationCase:
    """One row of the ablation.

    Attributes
    ----------
    key : str
        ``"earlier"``, ``"only_<change>"``, ``"default"``, ``"without_<change>"``, or the key of a
        :data:`SENSITIVITY` row.
    label : str
    kind : str
        One of :data:`KINDS`.
    loop : LoopOptions
    change : str
        The :data:`CHANGES` key of a ``"single"`` or ``"without"`` row, else ``""``.
    scaling : str
        ``"identified"``, ``"fitted"`` or ``"unit"`` (the backstepping controller's scaling, see
        :func:`fishlab.experiment.simulation.resolve_scaling`).
    servo_voltage : float
        V; NaN: the file's (``data/plant.toml``).
    """

    key: str
    label: str
    kind: str
    loop: LoopOptions
    change: str = ""
    scaling: str = "identified"
    servo_voltage: float = math.nan

    def specs(self, seeds: Sequence[int], duration: float | None = None) -> dict[str, list[TrialSpec]]:
        """``{controller: [TrialSpec per seed]}`` of this row. The PID's specs carry
        ``scaling="unit"`` (it uses no model), so rows that differ only in backstepping's scaling
        share its trials."""
        volts = self.servo_voltage if math.isfinite(self.servo_voltage) else None
        common = {"duration": duration, "loop": loop_overrides(self.loop), "servo_voltage": volts}
        return {name: [TrialSpec(name, int(s), scaling=self.scaling if name == "backstepping" else "unit",
                                 **common) for s in seeds]
                for name in CONTROLLERS}  # fmt: skip


def _apply(base: LoopOptions, source: LoopOptions, fields_: tuple[str, ...]) -> LoopOptions:
    return base.with_values(**{f: getattr(source, f) for f in fields_})


def ablation_cases(default: LoopOptions | None = None, earlier: LoopOptions | None = None,
                   sensitivity: bool = True) -> list[AblationCase]:  # fmt: skip
    """The ablation's rows (module docstring), from ``earlier`` (default
    :meth:`LoopOptions.paper_literal`) to ``default`` (default :meth:`LoopOptions.default`)."""
    default = LoopOptions.default() if default is None else default
    earlier = LoopOptions.paper_literal() if earlier is None else earlier
    cases = [AblationCase("earlier", "earlier loop (LoopOptions.paper_literal())", "earlier", earlier)]
    for key, (label, fields_) in CHANGES.items():
        cases.append(AblationCase(f"only_{key}", f"earlier loop + {label}", "single",
                                  _apply(earlier, default, fields_), change=key))  # fmt: skip
    cases.append(AblationCase("default", "all changes (the default loop)", "default", default))
    for key, (label, fields_) in CHANGES.items():
        cases.append(AblationCase(f"without_{key}", f"default loop without {label}", "without",
                                  _apply(default, earlier, fields_), change=key))  # fmt: skip
    if sensitivity:
        for row in SENSITIVITY:
            loop = default.with_values(**dict(row.loop))
            cases.append(AblationCase(row.key, row.label, "sensitivity", loop, scaling=row.scaling,
                                      servo_voltage=row.servo_voltage))  # fmt: skip
    return cases


@dataclass(frozen=True)
class AblationRow:
    """The result of one :class:`AblationCase`.

    Attributes
    ----------
    case : AblationCase
    trials : int
        Trials per controller.
    seeds : tuple of int
    duration : float
        s per trial.
    means, stds : dict
        ``{controller: {metric: mean / sample std over trials}}`` of every key of
        :meth:`fishlab.experiment.simulation.Trial.metrics` (std NaN for one trial).
    claims : dict
        ``{claim key: (backstepping, pid)}``, the means the paper's point rule compares
        (:func:`fishlab.experiment.claims.claim_values_from_rows`).
    decisions : dict
        ``{claim key: ClaimDecision}``: each claim decided with its uncertainty
        (:func:`fishlab.experiment.uncertainty.decide_claims`).
    outside_tank : dict
        ``{controller: mean fraction of the frames with the robot's centre outside the tank}``.
    rows : dict
        ``{controller: [sweep row per seed]}``.
    """

    case: AblationCase
    trials: int
    seeds: tuple
    duration: float
    means: dict
    stds: dict
    claims: dict
    decisions: dict
    outside_tank: dict
    rows: dict

    def status(self, claim: str) -> str:
        """The three-valued status of ``claim`` in this row."""
        return self.decisions[claim].status


def _duration(rows: Sequence[Mapping]) -> float:
    values = {r["duration"] for r in rows}
    if len(values) != 1:
        raise ValueError(f"ablation_row: the trials have different durations {sorted(values, key=str)}")
    value = values.pop()
    return ExperimentConfig.default().duration if value is None else float(value)


def ablation_row(case: AblationCase, rows: Mapping[str, Sequence[Mapping]], t_s: float | None = None,
                 settings: ClaimsSettings | None = None) -> AblationRow:  # fmt: skip
    """The :class:`AblationRow` of ``case`` from its trials' rows ``{controller: [row per seed]}``
    (sweep rows, or :func:`fishlab.experiment.claims.claim_row` rows with the metrics of
    :meth:`Trial.metrics`, ``seed``, ``duration`` and ``outside_tank``), paired by seed; ``t_s`` in
    s (default ``[timing] control_period``)."""
    t_s = ExperimentConfig.default().control_period if t_s is None else t_s
    bs, pid = list(rows["backstepping"]), list(rows["pid"])
    decisions = decide_claims(bs, pid, t_s, settings) if len(bs) > 1 else {}
    means, stds = {}, {}
    for name, trs in (("backstepping", bs), ("pid", pid)):
        values = {k: np.array([float(r[k]) for r in trs]) for k in _METRICS}
        means[name] = {k: float(v.mean()) for k, v in values.items()}
        stds[name] = {k: float(v.std(ddof=1)) if v.size > 1 else math.nan for k, v in values.items()}
    outside = {name: float(np.mean([r["outside_tank"] for r in trs])) for name, trs in (("backstepping", bs),
                                                                                         ("pid", pid))}
    return AblationRow(case, len(bs), tuple(int(r["seed"]) for r in bs), _duration(bs + pid), means, stds,
                       claim_values_from_rows(bs, pid), decisions, outside, {"backstepping": bs, "pid": pid})


def run_ablation(cases: Sequence[AblationCase], seeds: Sequence[int], duration: float | None = None,
                 scheduler=None, cache=None, progress: bool = False,
                 known: Mapping[str, Mapping[str, Sequence[Mapping]]] | None = None,
                 settings: ClaimsSettings | None = None) -> list[AblationRow]:  # fmt: skip
    """Run both controllers on every case on ``seeds`` (``duration`` s each; None: the
    reference's) in one :func:`fishlab.experiment.sweep.run_sweep` (``scheduler``, ``cache`` as
    there; the cache defaults to ``<results>/sweeps/nb06_claims/``) and reduce each case with
    :func:`ablation_row`.

    ``known``: ``{case key: {controller: [row per seed]}}`` already run on the same seeds and
    duration (e.g. the headline experiment as the ``"default"`` row); used instead of running
    again after checking the seeds and the duration.
    """
    known = {} if known is None else known
    seeds = [int(s) for s in seeds]
    plan, todo = {}, []
    for case in cases:
        if case.key in known:
            for name in CONTROLLERS:
                got = known[case.key][name]
                dur = duration or ExperimentConfig.default().duration
                if [int(r["seed"]) for r in got] != seeds or _duration(got) != dur:
                    raise ValueError(f"run_ablation: the known rows of {case.key!r} do not match the case "
                                     f"(seeds, duration)")  # fmt: skip
            continue
        plan[case.key] = case.specs(seeds, duration)
        todo += [s for specs in plan[case.key].values() for s in specs]
    by_spec = {}
    if todo:
        folder = default_cache_dir(CACHE_NAME) if cache is None else cache
        got = run_sweep(todo, scheduler=scheduler, cache=folder, progress=progress, name=CACHE_NAME)
        by_spec = dict(zip(todo, got, strict=True))
    out = []
    for case in cases:
        rows = known[case.key] if case.key in known else \
            {name: [by_spec[s] for s in specs] for name, specs in plan[case.key].items()}  # fmt: skip
        out.append(ablation_row(case, rows, settings=settings))
    return out


def ablation_table_rows(rows: Sequence[AblationRow]) -> list[dict]:
    """One flat row per (case, controller) for :func:`fishlab.viz.tables.ablation_markdown`:
    ``case`` (the row's label), ``controller``, ``trials``, ``duration`` (s),
    ``position_error_m``, ``orientation_error_deg``, ``steady_state_deg``, ``effort`` (rad s),
    ``saturated`` (fins-at-bound fraction), means over trials; also ``key``, ``position_std_m``,
    ``orientation_std_deg`` (sample standard deviations over trials), ``wall_contact_s`` (s) and
    ``outside_tank`` (fraction of frames with the centre outside the tank)."""
    flat = []
    for row in rows:
        for name in CONTROLLERS:
            m, s = row.means[name], row.stds[name]
            flat.append({
                "case": row.case.label, "key": row.case.key, "controller": name, "trials": row.trials,
                "duration": row.duration, "position_error_m": m["position_error_m"],
                "position_std_m": s["position_error_m"], "orientation_error_deg": m["orientation_error_deg"],
                "orientation_std_deg": s["orientation_error_deg"],
                "steady_state_deg": m["steady_state_orientation_error_deg"], "effort": m["effort"],
                "saturated": m["fins_at_bound_fraction"], "wall_contact_s": m["wall_contact_s"],
                "outside_tank": row.outside_tank[name],
            })  # fmt: skip
    return flat
