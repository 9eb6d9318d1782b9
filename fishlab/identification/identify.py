"""Identification of C_D, C_L, C_M and lambda from camera data (section IV-A): the entry point.

:func:`identify` runs the whole procedure on the columns of a session log (simulated by
:func:`~fishlab.identification.sessions.simulate_session` or read by
:func:`fishlab.sessionlog.read_session`) and returns an :class:`IdentificationResult`. The
pieces live in their own modules; this module re-exports their public names, so
``fishlab.identify`` (and ``from fishlab.identification import identify as idf``) gives them all:

1. :mod:`~fishlab.identification.design` — the protocol's settings (``data/identification.toml``);
   one experiment = single-fin turning (one fin beating, the other still at ``gamma_0``) to the
   periodic steady state, then both fins stopped at ``gamma_0``: the robot coasts;
2. :mod:`~fishlab.identification.sessions` — the protocol simulated on the plant and recorded like
   a live session (the sample log ``data/sample_session/``);
3. :mod:`~fishlab.identification.segments` — a session cut into its experiments;
4. the camera poses go through the extended high-gain observer
   (:func:`fishlab.identification.observer.estimate_states`, run two-sided offline) for
   body-fixed velocities and accelerations;
5. :mod:`~fishlab.identification.regression` — **stage 1**, the paper's procedure: coasting
   regression (``mldivide``) of eq. (7)-(8) for ``C_D, C_L, C_M`` with the stopped fins' load,
   steady-turning regression for ``lambda``, alternated to their common fixed point;
6. :mod:`~fishlab.identification.output_error` — **stage 2**, the same model fitted to the
   measured poses and mean velocities (no derivatives of noisy data);
7. :mod:`~fishlab.identification.bootstrap` — confidence intervals, bootstrap over experiments.

For your own robot: :func:`identify_session` runs it on a recorded session folder with your
robot file (its known values: masses, inertia, wetted area, fin geometry, fin beat) and
:func:`write_identified_robot` writes a NEW robot file with the identified values and their
provenance (never the shipped ``data/``). ``python -m fishlab.identification --session FOLDER
--robot my_robot.toml --out identified.toml`` (:mod:`fishlab.identification.cli`) does both.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from fishlab.identification.bootstrap import (
    one_step_bootstrap,
    percentile_interval,
    regression_bootstrap,
    resample_indices,
)
from fishlab.identification.design import PARAMETERS, IdentificationDesign, design_grid, robot_with_theta
from fishlab.identification.observer import CameraModel
from fishlab.identification.output_error import (
    frame_velocity_mean,
    model_coasting,
    model_turning_mean,
    refine_parameters,
)
from fishlab.identification.regression import (
    SegmentRows,
    coasting_bias_without_fins,
    fit_parameters,
    segment_rows,
)
from fishlab.identification.segments import IdentificationSegment, segment_session
from fishlab.identification.sessions import simulate_session, write_sample
from fishlab.params import RobotParams
from fishlab.sessionlog import git_commit, read_session

__all__ = [
    "PARAMETERS",
    "IdentificationDesign",
    "IdentificationResult",
    "IdentificationSegment",
    "SegmentRows",
    "coasting_bias_without_fins",
    "design_grid",
    "fit_parameters",
    "frame_velocity_mean",
    "identify",
    "identify_session",
    "session_camera",
    "model_coasting",
    "model_turning_mean",
    "one_step_bootstrap",
    "percentile_interval",
    "refine_parameters",
    "regression_bootstrap",
    "resample_indices",
    "robot_with_theta",
    "segment_rows",
    "segment_session",
    "simulate_session",
    "write_identified_robot",
    "write_sample",
]


@dataclass(frozen=True)
class IdentificationResult:
    """Identified parameters with bootstrap confidence intervals.

    Attributes
    ----------
    estimate : dict
        Final (stage 2, output-error) values ``{name: value}`` for :data:`PARAMETERS`
        (C_D, C_L dimensionless, C_M kg m^2, lambda dimensionless).
    ci : dict
        ``{name: (low, high)}``: percentile interval at ``level`` of the one-step bootstrap over
        experiments (drawn with replacement, seeded).
    regression : dict
        Stage 1 (the paper's EHGO + linear least squares, both regressions alternated).
    regression_ci : dict
        Its percentile bootstrap interval (the full stage-1 fit repeated per resample).
    samples, regression_samples : ndarray (B, 4)
        Bootstrap estimates.
    level : float
    rows : list of SegmentRows
    estimates : StateEstimates
        The observer output the regressions used.
    fit : dict or None
        Stage 2's fitted coasting states and data (see :func:`refine_parameters`).
    """

    estimate: dict
    ci: dict
    regression: dict
    regression_ci: dict
    samples: np.ndarray
    regression_samples: np.ndarray
    level: float
    rows: list
    estimates: object
    fit: dict | None = None

    def theta(self) -> np.ndarray:
        """Final estimates as an array in :data:`PARAMETERS` order."""
        return np.array([self.estimate[k] for k in PARAMETERS])

    def robot(self, robot: RobotParams) -> RobotParams:
        """``robot`` with the identified values."""
        return robot_with_theta(robot, self.theta())

    def summary_rows(self, truth: dict | None = None) -> list[dict]:
        """One row per parameter: ``parameter``, ``stage1``, ``stage1_ci``, ``stage2``,
        ``stage2_ci`` and, with ``truth`` (``{name: value}``, a simulated log's
        ``true_parameters``), ``true``, ``stage1_error``, ``stage2_error`` (relative).
        :func:`fishlab.viz.tables.identification_markdown` writes them as a table."""
        out = []
        for name in PARAMETERS:
            row = {"parameter": name, "stage1": self.regression[name], "stage1_ci": self.regression_ci[name],
                   "stage2": self.estimate[name], "stage2_ci": self.ci[name]}  # fmt: skip
            if truth is not None:
                true = float(truth[name])
                row |= {"true": true, "stage1_error": self.regression[name] / true - 1.0,
                        "stage2_error": self.estimate[name] / true - 1.0}  # fmt: skip
            out.append(row)
        return out


def identify(
    data: dict,
    robot: RobotParams,
    design: IdentificationDesign | None = None,
    rng: np.random.Generator | None = None,
    level: float = 0.95,
    camera: CameraModel | None = None,
    refine: bool = True,
) -> IdentificationResult:
    """Identify ``C_D, C_L, C_M, lambda`` from a session (simulated or ``read_session`` output).

    Stage 1 is the paper's procedure (extended HGO, then linear least squares on eq. (7)-(8)
    during coasting and on the beat-averaged balance of steady turning, alternated). Stage 2
    (``refine=True``) starts from it and fits the plant's simulated response to the measured
    poses (coasting) and mean velocities (steady turning): it uses the same model but no
    derivatives of noisy data, so it is not biased by observer lag or by noise in the
    regressors (see notebook 03). ``robot`` supplies the known quantities (masses, inertia,
    wetted area, fin geometry, bias, period); its values of the four identified parameters are
    not used. ``camera`` gives the pose noise used as residual weights (default
    ``data/observer.toml``; pass the camera your log was recorded with).
    """
    design = IdentificationDesign.default() if design is None else design
    rng = np.random.default_rng(design.seed) if rng is None else rng
    if not 0.0 < level < 1.0:
        raise ValueError("identify: level must be in (0, 1)")
    rows, estimates = segment_rows(data, robot, design)
    theta1 = fit_parameters(rows, design.iterations)
    if not np.all(np.isfinite(theta1)):
        raise ValueError("identify: the regression did not produce finite estimates")
    samples1 = regression_bootstrap(
        rows, resample_indices(rng, len(rows), design.bootstrap), design.iterations, lam0=theta1[3]
    )
    if refine:
        theta2, blocks, fit = refine_parameters(data, robot, rows, estimates, theta1, camera)
        samples2 = one_step_bootstrap(theta2, blocks, resample_indices(rng, len(blocks), design.bootstrap))
    else:
        theta2, samples2, fit = theta1, samples1, None
    return IdentificationResult(
        {k: float(v) for k, v in zip(PARAMETERS, theta2, strict=True)},
        percentile_interval(samples2, level),
        {k: float(v) for k, v in zip(PARAMETERS, theta1, strict=True)},
        percentile_interval(samples1, level),
        samples2, samples1, level, rows, estimates, fit,
    )  # fmt: skip


#: Header keys of :func:`~fishlab.identification.sessions.simulate_session`'s ``camera`` entry ->
#: :class:`~fishlab.identification.observer.CameraModel` fields.
_CAMERA_KEYS = {"frame_rate_hz": "frame_rate", "image_width_px": "image_width_px",
                "tank_length_m": "tank_length", "marker_noise_px": "marker_noise_px",
                "marker_separation_m": "marker_separation",
                "dropout_probability": "dropout_probability"}  # fmt: skip


def session_camera(header: dict) -> CameraModel:
    """The camera model a session was recorded with: the log header's ``camera`` entry where it
    has one (simulated logs), else ``data/observer.toml`` (``CameraModel.default()``)."""
    camera = CameraModel.default()
    given = header.get("camera") or {}
    changes = {field: float(given[key]) for key, field in _CAMERA_KEYS.items() if key in given}
    return camera.with_values(**changes) if changes else camera


def identify_session(folder, robot: RobotParams | None = None, design: IdentificationDesign | None = None,
                     level: float = 0.95):  # fmt: skip
    """:func:`identify` on a recorded session folder (:func:`fishlab.sessionlog.read_session`).

    ``robot`` (default Table I, ``data/robot.toml``) supplies the known values; the camera noise
    comes from the log (:func:`session_camera`). Returns ``(result, header)``: the log header
    says whether true values are known (``header["true_parameters"]``, simulated logs only).
    """
    robot = RobotParams.paper() if robot is None else robot
    header, data = read_session(folder)
    result = identify(data, robot, design, level=level, camera=session_camera(header))
    return result, header


def _fmt_interval(name: str, value: float, ci) -> str:
    return f"{name} = {value:.6g} [{ci[0]:.4g}, {ci[1]:.4g}]"


def write_identified_robot(path, result: IdentificationResult, robot: RobotParams, session, header: dict,
                           command: str = "", overwrite: bool = False) -> Path:  # fmt: skip
    """Write ``robot`` with the identified values (stage 2) to a NEW robot file at ``path``.

    Same layout as ``data/robot.toml`` (:meth:`fishlab.params.RobotParams.save`; never the shipped
    data folder; an existing file only with ``overwrite``), headed by comments giving the
    provenance: the command, time, fishlab commit, the session (its kind, rows, experiments and
    the commit it was recorded with), both stages' estimates with their bootstrap intervals, and
    the robot file every other value was copied from. Returns the path.
    """
    identified = result.robot(robot)
    pct = f"{100 * result.level:g} %"
    stage2 = ", ".join(_fmt_interval(k, result.estimate[k], result.ci[k]) for k in PARAMETERS)
    stage1 = ", ".join(_fmt_interval(k, result.regression[k], result.regression_ci[k]) for k in PARAMETERS)
    n_rows = len(result.estimates.t) if hasattr(result.estimates, "t") else "?"
    known = [f.name for f in fields(robot) if f.name not in (*PARAMETERS, "source")]
    logged = header.get("robot") or {}
    differ = [k for k in known if isinstance(logged.get(k), int | float)
              and not math.isclose(float(logged[k]), getattr(robot, k), rel_tol=1e-9)]  # fmt: skip
    lines = [
        "Robot file with C_D, C_L, C_M and lambda identified by fishlab (section IV-A); not a shipped file.",
        f"Written {datetime.now(UTC).isoformat(timespec='seconds')} by: "
        f"{command or 'fishlab.identification.identify.write_identified_robot'}",
        f"fishlab commit: {git_commit() or 'unknown'}",
        f"Session: {session} ({header.get('kind', header.get('mode', 'session log'))}; {n_rows} rows, "
        f"{len(result.rows)} experiments; recorded at commit {header.get('git_commit') or 'unknown'})",
        f"Stage 2 (output error), {pct} bootstrap intervals: {stage2}",
        f"Stage 1 (the paper's EHGO + least squares), {pct} intervals: {stage1}",
        f"Every other value copied from: {robot.source}",
    ]  # fmt: skip
    if differ:
        lines.append(f"NOTE: the log header lists other values than that file for: {', '.join(differ)}")
    return identified.save(path, header=lines, overwrite=overwrite)
