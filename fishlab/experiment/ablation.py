"""Ablation of the closed loop's fidelity choices (docs/design.md, decisions 7 and 9; notebook 06).

The default loop (``[loop]`` of ``data/experiment.toml``) departs from the earlier one
(:meth:`fishlab.settings.LoopOptions.paper_literal`) in four changes (:data:`CHANGES`):

* **beat-averaged feedback** — the controllers see the velocity averaged over the last beat;
* **beat-synchronous sampling** — samples at beat starts, with the default's latency, each command
  restarting the fin beat when it arrives (the firmware's rule);
* **tank walls** — the plant keeps the body inside the 2.3 m x 1.2 m area;
* **servo model** — the fins are driven by rate-limited servos.

:func:`ablation_cases` lists the rows: the earlier loop, each change alone applied to it, all
changes (the default), the default with each change removed, and sensitivity rows of the default
(the paper's 0.35 s solve time as latency, on arrival; the next-beat rule, under which any latency
in (0, T_p) delays every command by one beat, with the default's and with 0.35 s; servos at 4.8 V;
the pose at the beat boundary instead of the beat-averaged pose; K = 1
instead of the identified scaling; every identified function as fitted, Table I's ``K_m`` included,
instead of the validated ones of decision 12). :func:`run_ablation` runs
both controllers on each row (same seeds for every row) and keeps the means over trials of every
metric of :meth:`fishlab.experiment.simulation.Trial.metrics`, their standard deviations over
trials, the values of the paper's claims (:func:`fishlab.experiment.claims.claim_values`) and the
fraction of time the robot's centre is outside the tank.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fishlab.experiment.claims import claim_values
from fishlab.experiment.simulation import CONTROLLERS, Experiment, compare
from fishlab.model import ServoParams
from fishlab.settings import ExperimentConfig, LoopOptions

__all__ = [
    "CHANGES",
    "AblationCase",
    "AblationRow",
    "ablation_cases",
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


@dataclass(frozen=True)
class AblationCase:
    """One row of the ablation.

    Attributes
    ----------
    key : str
        ``"earlier"``, ``"only_<change>"``, ``"default"``, ``"without_<change>"``, or a
        sensitivity key (``"latency_paper"``, ``"next_beat"``, ``"latency_one_beat"``, ``"servo_4v8"``,
        ``"boundary_pose"``,
        ``"unit_scaling"``, ``"fitted_scaling"``).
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

    def run_kwargs(self) -> dict:
        """Keyword arguments of :func:`fishlab.experiment.simulation.run_trial` for this row."""
        kwargs = {"loop": self.loop, "scaling": self.scaling}
        if math.isfinite(self.servo_voltage):
            kwargs["servo"] = ServoParams.default(supply_voltage=self.servo_voltage)
        return kwargs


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
        late = default.with_values(latency_s=earlier.latency_s)
        cases += [
            AblationCase("latency_paper", f"default loop, latency {earlier.latency_s:g} s (the paper's solve "
                         "time; on arrival)", "sensitivity", late),
            AblationCase("next_beat", f"default loop, next-beat rule (latency {default.latency_s:.3g} s: "
                         "each command waits for the next beat)", "sensitivity",
                         default.with_values(command_effect="next_beat")),
            AblationCase("latency_one_beat", f"default loop, latency {earlier.latency_s:g} s, next-beat rule "
                         "(the earlier loop's timing)", "sensitivity",
                         late.with_values(command_effect="next_beat")),
            AblationCase("servo_4v8", f"default loop, servos at {LOW_SERVO_VOLTAGE:g} V", "sensitivity",
                         default, servo_voltage=LOW_SERVO_VOLTAGE),
            AblationCase("boundary_pose", "default loop, pose at the beat boundary (velocities averaged)",
                         "sensitivity", default.with_values(feedback="beat_average_velocity")),
            AblationCase("unit_scaling", "default loop, backstepping with K = 1", "sensitivity", default,
                         scaling="unit"),
            AblationCase("fitted_scaling", "default loop, backstepping with every identified function "
                         "(K_m as fitted)", "sensitivity", default, scaling="fitted"),
        ]  # fmt: skip
    return cases


@dataclass(frozen=True)
class AblationRow:
    """The result of one :class:`AblationCase`.

    Attributes
    ----------
    case : AblationCase
    trials : int
        Trials per controller.
    duration : float
        s per trial.
    means, stds : dict
        ``{controller: {metric: mean / std over trials}}`` of every key of
        :meth:`fishlab.experiment.simulation.Trial.metrics`.
    claims : dict
        :func:`fishlab.experiment.claims.claim_values` of the row's experiment:
        ``{claim key: (backstepping, pid)}``.
    outside_tank : dict
        ``{controller: mean fraction of the frames with the robot's centre outside the tank}``.
    scaling_kinds : dict
        ``{controller: the scaling kinds its trials recorded}`` (``Trial.info["scaling_kind"]``).
    """

    case: AblationCase
    trials: int
    duration: float
    means: dict
    stds: dict
    claims: dict
    outside_tank: dict
    scaling_kinds: dict


def _outside(exp: Experiment, name: str) -> float:
    cfg = ExperimentConfig.default()
    fractions = []
    for tr in exp.trials[name]:
        X, Y = tr.state[:, 0], tr.state[:, 1]
        fractions.append(np.mean((X < 0) | (X > cfg.tank_length) | (Y < 0) | (Y > cfg.tank_width)))
    return float(np.mean(fractions))


def _row(case: AblationCase, exp: Experiment) -> AblationRow:
    stds = {}
    for name, trials in exp.trials.items():
        rows = [tr.metrics() for tr in trials]
        stds[name] = {key: float(np.std([r[key] for r in rows])) for key in rows[0]}
    first = exp.trials[exp.controllers[0]]
    kinds = {name: tuple(sorted({tr.info["scaling_kind"] for tr in trs})) for name, trs in exp.trials.items()}
    return AblationRow(case, len(first), first[0].duration, exp.means(), stds, claim_values(exp),
                       {name: _outside(exp, name) for name in exp.controllers}, kinds)  # fmt: skip


def run_ablation(cases: list[AblationCase], trials: int, seed: int = 0, duration: float | None = None,
                 progress: bool = False, known: dict[str, Experiment] | None = None,
                 **trial_kwargs) -> list[AblationRow]:  # fmt: skip
    """Run both controllers on every case (``trials`` seeds from ``seed``, ``duration`` s each;
    ``trial_kwargs`` go to :func:`fishlab.experiment.simulation.run_trial`).

    ``known``: ``{case key: Experiment}`` already run with the same seeds, trials and duration
    (e.g. the headline experiment as the ``"default"`` row); it is used instead of running again
    after checking that it matches (loop, trials, duration).
    """
    known = {} if known is None else known
    out = []
    for case in cases:
        exp = known.get(case.key)
        if exp is not None:
            for name in CONTROLLERS:
                trs = exp.trials[name]
                if len(trs) != trials or trs[0].info["loop"] != case.loop or trs[0].seed != seed or (
                        duration is not None and trs[0].duration != duration):  # fmt: skip
                    raise ValueError(f"run_ablation: the known experiment for {case.key!r} does not match "
                                     f"the case (loop, trials, seed, duration)")  # fmt: skip
        else:
            exp = compare(CONTROLLERS, trials=trials, seed=seed, progress=progress, label=case.key,
                          duration=duration, **(trial_kwargs | case.run_kwargs()))  # fmt: skip
        out.append(_row(case, exp))
    return out


def ablation_table_rows(rows: list[AblationRow]) -> list[dict]:
    """One flat row per (case, controller), in the layout of
    :func:`fishlab.experiment.claims.robustness_markdown` (which writes the ablation table):
    ``case`` (the row's label), ``controller``, ``trials``, ``duration`` (s),
    ``position_error_m``, ``orientation_error_deg``, ``steady_state_deg``, ``effort`` (rad s),
    ``saturated`` (fins-at-bound fraction), means over trials; also ``key``, ``position_std_m``,
    ``orientation_std_deg`` (standard deviations over trials), ``wall_contact_s`` (s) and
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
