"""The paper's claims of section IV-B checked against simulated experiments, and result tables.

:func:`paper_claims` evaluates each claim (position and orientation scores, steady-state
orientation error, effort, solve time, response to the heading changes at t >= 150 s) on an
:class:`fishlab.experiment.simulation.Experiment`, with an explicit criterion and, when a claim
does not hold, diagnostics of why (saturated commands, distance from the reference, time outside
the tank, and whether the claim holds when the plant is replaced by the controller's own averaged
model). Given the rows of the loop ablation (:mod:`fishlab.experiment.ablation`) it also says,
measured, which of the loop's changes flip each claim. Given each claim's decision with its
uncertainty (:mod:`fishlab.experiment.uncertainty`: a paired bootstrap CI and three statuses) the
claim's status is that decision's, and the ablation's rows are judged by the same rule; without
one it is the paper's point rule on the means (:func:`claim_holds`). :func:`experiment_rows` and
:func:`run_cases` give the rows of the robustness tables; the Markdown tables notebook 06 saves
are written by :mod:`fishlab.viz.tables` (``claims_markdown``, ``summary_markdown``,
``robustness_markdown``; the ablation table too).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fishlab.experiment.simulation import Experiment, Trial, compare
from fishlab.metrics import HEADING_STEP_TIME
from fishlab.settings import ExperimentConfig

__all__ = [
    "Claim",
    "PAPER_STEADY_STATE_DEG",
    "PAPER_SOLVE_TIME_S",
    "SIGNIFICANT_RATIO",
    "paper_claims",
    "claim_holds",
    "row_status",
    "status_word",
    "claim_values",
    "claim_values_from_rows",
    "claim_row",
    "CLAIM_ROW_KEYS",
    "HEADING_STEP_TIME",
    "trial_diagnostics",
    "experiment_rows",
    "run_cases",
]

#: "a smaller steady-state error (about 4.5 deg on average)" (section IV-B).
PAPER_STEADY_STATE_DEG = 4.5
#: "The optimization problem (39) takes on average 0.35 s to solve" (MATLAB GA).
PAPER_SOLVE_TIME_S = 0.35
#: Our criterion for "significantly outperforms": backstepping's score at most this times PID's.
SIGNIFICANT_RATIO = 0.5
#: Our criterion for "about 4.5 deg": at most this fraction above it (smaller is better).
ABOUT_TOLERANCE = 0.5


@dataclass(frozen=True)
class Claim:
    """One claim of the paper and what the simulation says.

    Attributes
    ----------
    key : str
    statement : str         the paper's claim
    criterion : str         how we test it
    paper : str             the paper's number or finding
    backstepping, pid : float   simulated values (unit in ``unit``)
    unit : str
    holds : bool            the paper's point rule on the means (:func:`claim_holds`)
    reason : str            why it is not reproduced (empty when it is)
    ablation : str          what the loop ablation says about it (empty without ablation rows)
    flipped_by : tuple      the ablation cases whose status differs from their reference row
    decision : ClaimDecision or None
        The claim decided with its uncertainty (:func:`fishlab.experiment.uncertainty.decide_claims`).
    """

    key: str
    statement: str
    criterion: str
    paper: str
    backstepping: float
    pid: float
    unit: str
    holds: bool
    reason: str = ""
    ablation: str = ""
    flipped_by: tuple = ()
    decision: object = None

    @property
    def status(self) -> str:
        """The decision's status (``"reproduced"``, ``"inconclusive"``, ``"not reproduced"``) when
        there is one, else the point rule's ``"reproduced"`` or ``"NOT reproduced"``
        (:func:`status_word`)."""
        return self.decision.status if self.decision is not None else status_word(self.holds)

    @property
    def reproduced(self) -> bool:
        """Whether :attr:`status` is ``"reproduced"``."""
        return self.status == "reproduced"


def trial_diagnostics(trial: Trial, config: ExperimentConfig | None = None) -> dict[str, float]:
    """Facts about one trial used to explain a failed claim.

    Returns ``saturated`` (:meth:`Trial.fins_at_bound_fraction`: fraction of control steps with
    a fin at the amplitude bound), ``max_position_error_m``, ``outside_tank`` (fraction of time
    the centre is outside the 2.3 m x 1.2 m area; possible only without walls),
    ``final_position_error_m``, ``wall_contact_s`` (s), ``yaw_rate_wag_rms`` (rad/s: RMS over the
    control steps of the observer's yaw rate at the step minus its mean over the preceding beat,
    the within-beat wag an instantaneous view passes on).
    """
    cfg = ExperimentConfig.default() if config is None else config
    X, Y = trial.state[:, 0], trial.state[:, 1]
    outside = (X < 0) | (X > cfg.tank_length) | (Y < 0) | (Y > cfg.tank_width)
    e = trial.position_error()
    period = trial.info["plant_robot"].period
    wag = []
    for t_k in trial.control_t[trial.control_t >= period]:
        window = (trial.t > t_k - period + 1e-9) & (trial.t <= t_k + 1e-9)
        omega = trial.estimate[window, 5]
        if omega.size and np.all(np.isfinite(omega)):
            wag.append(omega[-1] - omega.mean())
    return {
        "saturated": trial.fins_at_bound_fraction(),
        "max_position_error_m": float(e.max()),
        "outside_tank": float(outside.mean()),
        "final_position_error_m": float(e[-1]),
        "wall_contact_s": float(trial.wall_contact_s),
        "yaw_rate_wag_rms": float(np.sqrt(np.mean(np.square(wag)))) if wag else float("nan"),
    }


def _mean_diag(exp: Experiment, name: str) -> dict[str, float]:
    rows = [trial_diagnostics(tr) for tr in exp.trials[name]]
    return {k: float(np.mean([r[k] for r in rows])) for k in rows[0]}


#: ``{claim key: the per-trial number it compares}``: keys of :func:`claim_row` (and of the rows of
#: :func:`fishlab.experiment.sweep.run_sweep`), averaged over the trials by :func:`claim_values_from_rows`.
CLAIM_ROW_KEYS = {
    "position_score": "position_error_m",
    "orientation_score": "orientation_error_deg",
    "steady_state": "steady_state_orientation_error_deg",
    "effort": "effort",
    "solve_time": "solve_time_s",
    "heading_steps": "late_orientation_error_deg",
}


def claim_row(trial: Trial) -> dict[str, float]:
    """The per-trial numbers of :data:`CLAIM_ROW_KEYS`, as in a sweep's rows: time-averaged position
    (m) and orientation (deg) errors, the steady-state orientation error (deg), effort (rad s) and
    the median step time (s) of :meth:`Trial.metrics`, and ``late_orientation_error_deg``, the
    orientation error averaged over ``t >= HEADING_STEP_TIME`` (deg; NaN for trials not longer
    than that, :meth:`Trial.orientation_error_after_deg`)."""
    m = trial.metrics()
    row = {key: m[key] for key in CLAIM_ROW_KEYS.values() if key in m}
    row["late_orientation_error_deg"] = trial.orientation_error_after_deg(HEADING_STEP_TIME)
    return row


def claim_values_from_rows(backstepping: list[dict], pid: list[dict]) -> dict[str, tuple[float, float]]:
    """``{claim key: (backstepping, pid)}`` from per-trial rows holding the keys of
    :data:`CLAIM_ROW_KEYS` (:func:`claim_row`, or the rows of a sweep): each number is the mean
    over the controller's trials (units of :data:`_TEXT`). The one aggregation of the claims:
    :func:`claim_values` and the claims map (:mod:`fishlab.experiment.claims_map`) both use it."""
    if not backstepping or not pid:
        raise ValueError("claim_values_from_rows: need at least one trial of each controller")

    def mean(rows, key):
        return float(np.mean([r[key] for r in rows]))

    return {claim: (mean(backstepping, key), mean(pid, key)) for claim, key in CLAIM_ROW_KEYS.items()}


def claim_values(exp: Experiment) -> dict[str, tuple[float, float]]:
    """``{claim key: (backstepping, pid)}``: the numbers each claim compares (units of
    :data:`_TEXT`), means over the trials of :func:`claim_row`: time-averaged position (m) and
    orientation (deg) errors, steady-state orientation error (deg), effort (rad s), median step
    time (s), orientation error averaged over ``t >= 150 s`` (deg; NaN for shorter trials)."""
    return claim_values_from_rows([claim_row(tr) for tr in exp.trials["backstepping"]],
                                  [claim_row(tr) for tr in exp.trials["pid"]])  # fmt: skip


def claim_holds(key: str, bs: float, pid: float, t_s: float) -> bool:
    """Whether claim ``key`` holds for the values ``(bs, pid)`` of :func:`claim_values`
    (``t_s`` in s for the solve-time claim)."""
    return _holds(key, bs, pid, t_s)


def _holds(key: str, bs: float, pid: float, t_s: float) -> bool:
    if not (math.isfinite(bs) and math.isfinite(pid)):
        return False
    if key == "orientation_score":
        return bs <= SIGNIFICANT_RATIO * pid
    if key == "steady_state":
        return bs < pid and bs <= (1.0 + ABOUT_TOLERANCE) * PAPER_STEADY_STATE_DEG
    if key == "solve_time":
        return bs < t_s
    return bs < pid


_TEXT = {
    "position_score": ("backstepping tracks the position better than PID (Figs. 5, 7a)",
                       "time-averaged position error, backstepping < PID", "backstepping < PID", "m"),
    "orientation_score": ("backstepping significantly outperforms PID in orientation (Figs. 6, 7b)",
                          f"time-averaged angle error, backstepping <= {SIGNIFICANT_RATIO:g} x PID",
                          "backstepping << PID", "deg"),
    "steady_state": ("backstepping has the smaller steady-state orientation error, about 4.5 deg",
                     f"mean angle error over the last window, backstepping < PID and <= "
                     f"{(1 + ABOUT_TOLERANCE) * PAPER_STEADY_STATE_DEG:g} deg (about 4.5 deg or better)",
                     "about 4.5 deg", "deg"),
    "effort": ("backstepping spends less control effort than PID (Fig. 8)",
               "sum of both fins' amplitude integrals, backstepping < PID", "backstepping < PID", "rad s"),
    "solve_time": ("the allocation (39) is solved well within t_s = 1 s",
                   "median wall time of a control step < t_s (fast allocation, Python)",
                   f"{PAPER_SOLVE_TIME_S} s (MATLAB GA)", "s"),
    "heading_steps": ("backstepping responds to the sudden heading changes at t >= 150 s",
                      "angle error averaged over t >= 150 s, backstepping < PID",
                      "backstepping recovers quickly", "deg"),
}  # fmt: skip


def status_word(holds: bool) -> str:
    """A claim's status: ``"reproduced"`` or ``"NOT reproduced"`` (:attr:`Claim.status`)."""
    return "reproduced" if holds else "NOT reproduced"


def row_status(key: str, row, t_s: float) -> str:
    """The status of claim ``key`` in an ablation row: its decision's (three-valued) when the row
    carries decisions (``row.decisions``), else the point rule's word on its means."""
    decisions = getattr(row, "decisions", None)
    if decisions:
        return decisions[key].status
    return status_word(_holds(key, *row.claims[key], t_s))


def _ablation_reason(key: str, unit: str, rows, t_s: float) -> tuple[str, tuple]:
    """The ablation's account of claim ``key`` (measured), and the keys of the rows that flip it."""
    by = {r.case.key: r for r in rows}
    for needed in ("earlier", "default"):
        if needed not in by:
            raise ValueError(f"paper_claims: the ablation rows have no {needed!r} row")

    def status(row) -> str:
        return row_status(key, row, t_s)

    def value(row) -> str:
        bs, pid = row.claims[key]
        return f"{bs:.3g} vs {pid:.3g} {unit}"

    earlier, default = by["earlier"], by["default"]
    parts = [f"earlier loop: {status(earlier)} ({value(earlier)})",
             f"default loop: {status(default)} ({value(default)})"]  # fmt: skip
    flipped = []
    def label(row) -> str:
        text = row.case.label
        for prefix in ("earlier loop + ", "default loop without ", "default loop, "):
            text = text.replace(prefix, "")
        return text

    for kind, ref, intro, none in (
        ("single", earlier, "alone on the earlier loop, ",
         "no single change flips the earlier loop's status"),
        ("without", default, "removed from the default, ",
         "removing any one change keeps the default's status"),
        ("sensitivity", default, "sensitivity: ", "no sensitivity row changes the default's status"),
    ):  # fmt: skip
        hits = [r for r in rows if r.case.kind == kind and status(r) != status(ref)]
        flipped += [r.case.key for r in hits]
        if hits:
            found = (f"{label(r)} gives {status(r)} ({value(r)})" for r in hits)
            parts.append(intro + "; ".join(found))
        else:
            parts.append(none)
    return "; ".join(parts), tuple(flipped)


def paper_claims(experiment: Experiment, design=None, ablation=None, decisions=None,
                 design_decisions=None) -> dict[str, Claim]:  # fmt: skip
    """Each claim of section IV-B on ``experiment`` (the fin-resolved plant).

    ``design``: the same comparison with the controllers' own averaged model as the plant
    (``run_trial(plant_model="averaged")``), an :class:`Experiment` or ``{controller: [rows]}``
    (:func:`claim_row` or sweep rows); when given, the reason of a claim that is not reproduced
    says whether it holds there (i.e. whether plant-model mismatch explains the failure), by the
    point rule or, with ``design_decisions`` (``{claim key: ClaimDecision}`` on the design
    model), by their statuses.
    ``ablation``: the rows of :func:`fishlab.experiment.ablation.run_ablation` (with an
    ``"earlier"`` and a ``"default"`` row); when given, each claim's ``ablation`` text says under
    which rows its status differs (:func:`row_status`): a change alone on the earlier loop, a
    change removed from the default loop, or a sensitivity row of the default.
    ``decisions``: ``{claim key: ClaimDecision}`` on ``experiment``'s trials
    (:func:`fishlab.experiment.uncertainty.decide_claims`); each claim's status is then its
    decision's.
    """
    for name in ("backstepping", "pid"):
        if name not in experiment.trials:
            raise ValueError(f"paper_claims: the experiment has no {name!r} trials")
    t_s = experiment.trials["backstepping"][0].info["control_period"]
    values = claim_values(experiment)
    design_values = None
    if design is not None:
        design_values = claim_values(design) if isinstance(design, Experiment) else \
            claim_values_from_rows(design["backstepping"], design["pid"])  # fmt: skip
    diag = {name: _mean_diag(experiment, name) for name in ("backstepping", "pid")}
    claims = {}
    for key, (bs, pid) in values.items():
        statement, criterion, paper, unit = _TEXT[key]
        holds = _holds(key, bs, pid, t_s)
        decision = None if decisions is None else decisions[key]
        reproduced = holds if decision is None else decision.status == "reproduced"
        reason = ""
        if not reproduced:
            d = diag["backstepping"]
            parts = [
                f"backstepping has a fin at the 40 deg bound in {100 * d['saturated']:.0f} % of steps",
                f"its position error reaches {d['max_position_error_m']:.2f} m",
            ]
            if d["outside_tank"] > 0:
                parts.append(f"it is outside the tank {100 * d['outside_tank']:.0f} % of the time (no walls)")
            if d["wall_contact_s"] > 0:
                parts.append(f"it touches the tank walls for {d['wall_contact_s']:.0f} s")
            if key == "heading_steps" and not math.isfinite(bs):
                parts = ["the trials are shorter than 150 s"]
            if key == "steady_state" and not math.isfinite(bs):
                parts = ["the trials are shorter than the steady-state window"]
            if design_values is not None:
                dbs, dpid = design_values[key]
                if design_decisions is not None:
                    word = f"is {design_decisions[key].status}"
                    there = word == "reproduced"
                else:
                    there = _holds(key, dbs, dpid, t_s)
                    word = "holds" if there else "does not hold either"
                parts.append(
                    f"on the averaged design model the claim {word} ({dbs:.3g} vs {dpid:.3g} {unit})"
                    + ("; the gap is the averaged model (10) vs plant mismatch" if there else "")
                )
            reason = "; ".join(parts)
        text, flipped = _ablation_reason(key, unit, ablation, t_s) if ablation else ("", ())
        claims[key] = Claim(key, statement, criterion, paper, float(bs), float(pid), unit, holds, reason,
                            text, flipped, decision)  # fmt: skip
    return claims


def experiment_rows(experiment: Experiment, case: str) -> list[dict]:
    """Rows ``{"case", "controller", metrics..., "steady_state_deg", "saturated", "trials",
    "duration"}`` of one experiment (one per controller), for the robustness tables."""
    rows = []
    for name, summary in experiment.summary().items():
        diag = _mean_diag(experiment, name)
        rows.append({"case": case, "controller": name, **summary,
                     "steady_state_deg": experiment.steady_state_orientation_error_deg(name),
                     "saturated": diag["saturated"], "trials": len(experiment.trials[name]),
                     "duration": experiment.trials[name][0].duration})  # fmt: skip
    return rows


def run_cases(cases: dict[str, dict], trials: int, seed: int = 0, progress: bool = True,
              **common) -> list[dict]:  # fmt: skip
    """Run :func:`fishlab.experiment.simulation.compare` (both controllers) for each case ``{label: run_trial
    kwargs}``; returns the :func:`experiment_rows` of every case."""
    rows = []
    for label, kwargs in cases.items():
        exp = compare(trials=trials, seed=seed, progress=progress, label=label, **(common | kwargs))
        rows += experiment_rows(exp, label)
    return rows
