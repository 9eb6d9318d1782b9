"""Notebook 06's robustness studies (beyond the paper) on :mod:`fishlab.experiment.sweep`, with the
spread over seeds.

The section IV-B comparison (both controllers, the default loop) under

* **plant mismatch** (``"mismatch"``): the simulated robot's ``C_D``, ``C_L`` or ``lambda`` off by
  +-20 % (``TrialSpec.plant_robot``), the controllers keep Table I and the identified scaling;
* **the fin bias** (``"bias"``): ``gamma_0`` in {30, 45, 60} deg for controller and plant, with
  ``K = 1`` (the identified scaling is valid at 45 deg only; at 30 deg the servo range caps the
  amplitude bound at 30 deg, the spec's override ``fin_beat.amplitude_max_deg``,
  :func:`fishlab.experiment.sweep.bias_amplitude_cap`);
* **other references** (``"reference"``): circle, figure-eight and lawnmower survey, each over its
  own length, identified scaling.

:func:`robustness_cases` lists them, :func:`run_robustness` runs every case for both controllers
on the same seeds through :func:`fishlab.experiment.sweep.run_sweep` (cached, any scheduler) and
returns one row per (case, controller) with the mean and the sample standard deviation over the
seeds of each metric; :func:`experiment_case_rows` gives the same row for an already-run
:class:`fishlab.experiment.simulation.Experiment` (the nominal experiment). The rows feed
:func:`fishlab.viz.tables.robustness_markdown` and :func:`fishlab.viz.figures.robustness_figure`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from fishlab import reference as references
from fishlab.experiment.simulation import CONTROLLERS, Experiment
from fishlab.experiment.sweep import REFERENCES, TrialSpec, bias_amplitude_cap, default_cache_dir, run_sweep
from fishlab.params import RobotParams
from fishlab.scaling import choose_robot

__all__ = [
    "STUDIES",
    "ROBUSTNESS_METRICS",
    "MISMATCH_FACTORS",
    "BIASES_DEG",
    "CACHE_NAME",
    "RobustnessCase",
    "robustness_cases",
    "run_robustness",
    "experiment_case_rows",
]

#: The studies, in table order.
STUDIES = ("mismatch", "bias", "reference")
#: ``{row key: (sweep row / trial metric key)}``: the numbers each row reports (mean and ``_std``).
ROBUSTNESS_METRICS = {
    "position_error_m": "position_error_m",
    "orientation_error_deg": "orientation_error_deg",
    "steady_state_deg": "steady_state_orientation_error_deg",
    "effort": "effort",
    "saturated": "fins_at_bound_fraction",
}
#: Plant-mismatch factors of ``C_D``, ``C_L``, ``lambda``.
MISMATCH_FACTORS = (0.8, 1.2)
#: Fin biases of the ``"bias"`` study (deg).
BIASES_DEG = (30.0, 45.0, 60.0)
#: The sweep's cache: ``<results>/sweeps/nb06_robustness/``.
CACHE_NAME = "nb06_robustness"
# (robot.toml key, RobotParams field, plain label, mathtext label)
_MISMATCH = (("body.drag_coef", "drag_coef", "C_D", r"$C_D$"),
             ("body.lift_coef", "lift_coef", "C_L", r"$C_L$"),
             ("fin.normal_force_coef", "normal_force_coef", "lambda", r"$\lambda$"))  # fmt: skip
_REFERENCES = (("circle", "circle"), ("figure_eight", "figure-eight"), ("lawnmower", "lawnmower"))


@dataclass(frozen=True)
class RobustnessCase:
    """One case of the robustness study.

    Attributes
    ----------
    study : {"mismatch", "bias", "reference"}
    case : str
        Plain-text label (tables), e.g. ``"C_D -20 %"``.
    label : str
        Label with symbols and units for figures (matplotlib mathtext), e.g. ``"$C_D$ $-20$ %"``.
    spec : dict
        :class:`fishlab.experiment.sweep.TrialSpec` fields of the case (``plant_robot``,
        ``gamma0_deg``, ``scaling``, ``reference``).
    """

    study: str
    case: str
    label: str
    spec: dict = field(default_factory=dict, hash=False, compare=False)

    def specs(self, seeds, duration: float | None) -> list[TrialSpec]:
        """One spec per (seed, controller), seeds outermost."""
        return [TrialSpec(c, int(s), duration=duration, **self.spec) for s in seeds for c in CONTROLLERS]


def robustness_cases(robot: RobotParams | None = None) -> list[RobustnessCase]:
    """The cases of the module docstring, in table order (mismatch, bias, references), for
    ``robot`` (default the chosen robot, :func:`fishlab.scaling.choose_robot`; the specs run on the
    chosen robot file, so pass the robot it gives)."""
    robot = choose_robot().robot if robot is None else robot
    cases = []
    for key, name, plain, tex in _MISMATCH:
        for k in MISMATCH_FACTORS:
            pct = round(100 * (k - 1))
            cases.append(RobustnessCase("mismatch", f"{plain} {pct:+d} %", f"{tex} ${pct:+d}$ %",
                                        {"plant_robot": {key: k * getattr(robot, name)}}))  # fmt: skip
    for g in BIASES_DEG:
        amp = bias_amplitude_cap(robot, g)
        bias = None if math.isclose(g, math.degrees(robot.gamma0)) else g
        spec = {"gamma0_deg": bias, "scaling": "unit"}
        if bias is not None and amp < math.degrees(robot.amplitude_max):
            spec["robot"] = {"fin_beat.amplitude_max_deg": amp}  # the fin stays in the servo range
        cases.append(RobustnessCase(
            "bias", f"gamma_0 {g:g} deg (A_max {amp:.0f} deg), K = 1",
            rf"$\gamma_0$ = {g:g}°" + "\n" + rf"($\gamma_{{A,\max}}$ = {amp:.0f}°, $K$ = 1)",
            spec))  # fmt: skip
    for key, plain in _REFERENCES:
        cases.append(RobustnessCase("reference", plain, plain, {"reference": key}))
    return cases


def _spread(values) -> tuple[float, float]:
    arr = np.asarray(values, dtype=float)
    return float(np.mean(arr)), (float(np.std(arr, ddof=1)) if arr.size > 1 else math.nan)


def _row(study: str, case: str, label: str, controller: str, per_trial: list[dict], duration: float) -> dict:
    """``per_trial``: rows with the metric keys of :data:`ROBUSTNESS_METRICS` (sweep rows or
    :meth:`Trial.metrics`)."""
    row = {"study": study, "case": case, "label": label, "controller": controller, "trials": len(per_trial),
           "duration": duration}  # fmt: skip
    for out, key in ROBUSTNESS_METRICS.items():
        row[out], row[f"{out}_std"] = _spread([t[key] for t in per_trial])
    row["trial_rows"] = list(per_trial)
    return row


def run_robustness(cases: list[RobustnessCase], seeds, duration: float | None = None, scheduler=None,
                   cache=None, progress: bool = True) -> list[dict]:  # fmt: skip
    """Run both controllers on every case with the same ``seeds`` (``duration`` s, None: each
    reference's own length) through :func:`fishlab.experiment.sweep.run_sweep` (``scheduler`` as
    there; ``cache`` default ``<results>/sweeps/nb06_robustness/``, False: none).

    Returns one row per (case, controller): ``study``, ``case``, ``label``, ``controller``,
    ``trials``, ``duration`` (s), and for each key of :data:`ROBUSTNESS_METRICS` the mean over the
    seeds and ``<key>_std``, the sample standard deviation over the seeds (NaN for one seed);
    ``trial_rows``, the trials' sweep rows (seed order), for deciding a comparison per case
    (:func:`fishlab.experiment.uncertainty.decide_claim`).
    Raises ``RuntimeError`` naming the first trial that failed.
    """
    seeds = [int(s) for s in seeds]
    if not seeds:
        raise ValueError("run_robustness: no seeds")
    per_case = [case.specs(seeds, duration) for case in cases]
    flat = [s for specs in per_case for s in specs]
    folder = default_cache_dir(CACHE_NAME) if cache is None else cache
    rows = run_sweep(flat, scheduler=scheduler, cache=folder, progress=progress, name=CACHE_NAME)
    for spec, row in zip(flat, rows, strict=True):
        if row.get("error"):
            raise RuntimeError(f"run_robustness: trial {spec.to_json()} failed: {row['error']}")
    out, i = [], 0
    for case, specs in zip(cases, per_case, strict=True):
        mine = rows[i:i + len(specs)]
        i += len(specs)
        length = duration if duration is not None else _reference_length(case.spec.get("reference", "paper"))
        for controller in CONTROLLERS:
            trials = [r for s, r in zip(specs, mine, strict=True) if s.controller == controller]
            out.append(_row(case.study, case.case, case.label, controller, trials, length))
    return out


def _reference_length(name: str) -> float:
    """s, the full length of the reference a spec names."""
    return float(getattr(references, REFERENCES[name])().duration)


def experiment_case_rows(experiment: Experiment, case: str = "nominal", label: str = "nominal",
                         study: str = "nominal") -> list[dict]:  # fmt: skip
    """The rows of :func:`run_robustness` for an already-run experiment (one per controller)."""
    out = []
    for name in CONTROLLERS:
        trials = experiment.trials[name]
        per_trial = [tr.metrics() | {"seed": tr.seed} for tr in trials]
        out.append(_row(study, case, label, name, per_trial, trials[0].duration))
    return out
