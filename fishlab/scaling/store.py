"""The scaling files ``data/scaling*.toml``: writer, strict loader, the shipped defaults and variants."""

from __future__ import annotations

import datetime as _dt
import functools
import hashlib
import math
import subprocess
from pathlib import Path

from fishlab.params import DATA_DIR, ParameterError, RobotParams, data_path, read_toml_strict
from fishlab.scaling.fit import (
    COMPONENTS,
    FEATURES,
    IdentifiedScaling,
    ScalingFit,
    ScalingRun,
    _progress,
    evaluate_fit,
    identify_scaling,
)
from fishlab.scaling.steady import ScalingGrid, default_grid, heldout_grid, plant_steady_state

__all__ = [
    "SCALING_FILE", "VARIANTS", "scaling_toml", "write_scaling", "load_scaling", "default_scaling",
    "controller_scaling", "heldout_r2", "variant_robot", "variant_scaling_file", "is_shipped_data",
]  # fmt: skip

#: The committed scaling functions.
SCALING_FILE = data_path("scaling.toml")

#: Labelled robot variants beyond the paper the scaling can be identified for:
#: ``name -> (RobotParams method name, description)``; the method maps Table I's robot to the variant.
VARIANTS: dict[str, tuple[str, str]] = {
    "slender_body_yaw": (
        "with_slender_body_yaw_inertia",
        "slender-body yaw added inertia J_az = -rho pi H^2 L^3 / 120 "
        "(RobotParams.with_slender_body_yaw_inertia), beyond the paper",
    ),
}


# --- file -----------------------------------------------------------------------------------------
_SCHEMA: dict[str, dict[str, type]] = {
    "provenance": {
        "generated": str, "commit": str, "command": str, "robot_file": str, "robot_sha256": str,
        "method": str,
    },
    "validity": {"gamma0_deg": float, "period": float, "amplitude_max_deg": float, "zeta_min": float,
                 "zeta_max": float},
    "grid": {"amplitudes_deg": list, "zetas": list, "ratios": list, "tolerance": float,
             "floor_fraction": float, "runs": int},
    "model": {"features": list, "x": str, "s": str},
    "coefficients": {"K_fx": list, "K_fy": list, "K_m": list},
    "statistics_train": {f"{c}_{m}": float for c in COMPONENTS for m in ("r2", "rms")}
    | {"speed_nrmse": float, "omega_nrmse": float, "omega_rms": float, "n_runs": int},
    "statistics_heldout": {f"{c}_{m}": float for c in COMPONENTS for m in ("r2", "rms")}
    | {"speed_nrmse": float, "omega_nrmse": float, "omega_rms": float, "n_runs": int},
}  # fmt: skip


# the files that determine the identified numbers (a change in any of them marks the commit dirty)
_SOURCES = (
    "fishlab/scaling", "fishlab/model.py", "fishlab/fins.py", "fishlab/params.py", "data/robot.toml",
)  # fmt: skip


def _git_commit() -> str:
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=DATA_DIR.parent, capture_output=True, text=True, timeout=10
        )
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no", "--", *_SOURCES],
            cwd=DATA_DIR.parent, capture_output=True, text=True, timeout=10,
        )  # fmt: skip
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    if out.returncode != 0:
        return "unknown"
    return out.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "")


def _sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _same_robot(a: RobotParams, b: RobotParams) -> bool:
    """The same values (the ``source`` labels aside)."""
    return a.with_values(source="") == b.with_values(source="")


def _fmt(value: float) -> str:
    return repr(float(value))


def _array(values) -> str:
    return "[" + ", ".join(_fmt(v) for v in values) + "]"


def scaling_toml(
    fit: ScalingFit,
    robot: RobotParams,
    grid: ScalingGrid,
    tol: float,
    train: dict[str, float],
    heldout: dict[str, float],
    generated: str | None = None,
    commit: str | None = None,
    variant: str | None = None,
    command: str | None = None,
) -> str:
    """The text of a scaling file (see ``data/scaling.toml``).

    ``variant`` (a key of :data:`VARIANTS`, or None for Table I's robot) is named in the header,
    the provenance ``command`` and ``method``; ``robot`` must then be that variant. ``command``
    (default: the shipped file's ``python -m fishlab.scaling --write [--variant NAME]``) is the
    command line recorded in the header and the provenance.
    """
    if variant is not None and variant not in VARIANTS:
        raise ValueError(f"scaling_toml: unknown variant {variant!r} (expected one of {sorted(VARIANTS)})")
    generated = generated or _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ")
    commit = commit or _git_commit()
    robot_file = Path(robot.source)
    try:
        robot_name = robot_file.resolve().relative_to(DATA_DIR.parent).as_posix()
    except ValueError:
        robot_name = str(robot_file)
    sha = _sha256(robot_file) if robot_file.is_file() else "unknown"
    if sha != "unknown" and variant is None and not _same_robot(robot, RobotParams.from_toml(robot_file)):
        # a robot changed in memory (with_values keeps the source): the file is not its robot
        sha, robot_name = "unknown", f"{robot_name} (changed in memory)"
    method = (
        "plant (fishlab.model.simulate_plant) from rest to its periodic steady state (beat-start velocity "
        "change < tolerance); averaged-model equilibrium f(v_bar) + sum K fbar = 0 at the plant's "
        "cycle-averaged velocity (linear in the coefficients); weighted linear least squares, row weight "
        "1/max(|fbar|, floor_fraction * max|fbar|)"
    )
    default_command = "python -m fishlab.scaling --write"
    header = []
    if variant is not None:
        default_command += f" --variant {variant}"
        method = f"robot variant '{variant}' of {robot_name}: {VARIANTS[variant][1]}; " + method
        header = [f"# ROBOT VARIANT '{variant}' (not Table I): {VARIANTS[variant][1]}."]
    command = default_command if command is None else command
    lines = [
        "# Scaling functions K_fx, K_fy, K_m of the averaged model, eq. (10), identified against the plant.",
        *header,
        f"# GENERATED by `{command}`: do not edit by hand.",
        "# K(gamma_A, zeta) = sum_j coefficients[j] * features[j](x, s),",
        "# x = gamma_A / amplitude_max, s = ln(zeta) / ln(zeta_max); same K for the left and right fin.",
        "",
        "[provenance]",
        f'generated = "{generated}"',
        f'commit = "{commit}"',
        f'command = "{command}"',
        f'robot_file = "{robot_name}"',
        f'robot_sha256 = "{sha}"',
        f'method = "{method}"',
        "",
        "[validity]",
        f"gamma0_deg = {_fmt(math.degrees(robot.gamma0))}",
        f"period = {_fmt(robot.period)}",
        f"amplitude_max_deg = {_fmt(math.degrees(robot.amplitude_max))}",
        f"zeta_min = {_fmt(robot.zeta_min)}",
        f"zeta_max = {_fmt(robot.zeta_max)}",
        "",
        "[grid]",
        f"amplitudes_deg = {_array(math.degrees(a) for a in grid.amplitudes)}",
        f"zetas = {_array(grid.zetas)}",
        f"ratios = {_array(grid.ratios)}  # gamma_AL / gamma_AR: 0 single fin, 1 symmetric",
        f"tolerance = {_fmt(tol)}  # m/s, rad/s: steady-state detection",
        f"floor_fraction = {_fmt(fit.floor_fraction)}",
        f"runs = {grid.size}",
        "",
        "[model]",
        "features = [" + ", ".join(f'"{f}"' for f in FEATURES) + "]",
        'x = "gamma_A / amplitude_max"',
        's = "ln(zeta) / ln(zeta_max)"',
        "",
        "[coefficients]",
    ]
    lines += [f"{name} = {_array(fit.coefficients[k])}" for k, name in enumerate(COMPONENTS)]
    for section, stats in (("statistics_train", train), ("statistics_heldout", heldout)):
        lines += ["", f"[{section}]"]
        for key in _SCHEMA[section]:
            lines.append(f"{key} = {int(stats[key])}" if key == "n_runs" else f"{key} = {stats[key]:.6g}")
    return "\n".join(lines) + "\n"


def _load_raw(path: Path) -> dict:
    return read_toml_strict(path, _SCHEMA)


def load_scaling(path=None) -> IdentifiedScaling:
    """Load and validate a scaling file (default ``data/scaling.toml``).

    Raises
    ------
    ParameterError
        Naming the file and key: missing/unknown sections or keys, wrong types, a feature list
        that differs from :data:`FEATURES`, coefficient rows of the wrong length or non-finite,
        an invalid validity box.
    """
    path = SCALING_FILE if path is None else Path(path)
    raw = _load_raw(path)
    features = raw["model"]["features"]
    if tuple(features) != FEATURES:
        raise ParameterError(f"{path}: [model] features = {features!r} must be {list(FEATURES)!r}")
    rows = []
    for name in COMPONENTS:
        row = raw["coefficients"][name]
        if len(row) != len(FEATURES) or not all(
            isinstance(c, int | float) and not isinstance(c, bool) and math.isfinite(c) for c in row
        ):
            raise ParameterError(
                f"{path}: [coefficients] {name} must be {len(FEATURES)} finite numbers, got {row!r}"
            )
        rows.append(tuple(float(c) for c in row))
    val = raw["validity"]
    for key in ("gamma0_deg", "period", "amplitude_max_deg", "zeta_min", "zeta_max"):
        if not math.isfinite(val[key]) or val[key] <= 0:
            raise ParameterError(f"{path}: [validity] {key} = {val[key]!r} must be a finite number > 0")
    if not val["zeta_min"] < 1.0 < val["zeta_max"]:
        raise ParameterError(f"{path}: [validity] need zeta_min < 1 < zeta_max")
    if not val["gamma0_deg"] < 180.0:
        raise ParameterError(f"{path}: [validity] gamma0_deg = {val['gamma0_deg']!r} must be < 180")
    return IdentifiedScaling(
        tuple(rows),
        math.radians(val["gamma0_deg"]),
        float(val["period"]),
        math.radians(val["amplitude_max_deg"]),
        float(val["zeta_min"]),
        float(val["zeta_max"]),
        source=str(path),
    )


@functools.cache
def default_scaling() -> IdentifiedScaling:
    """The committed scaling (``data/scaling.toml``), loaded once per process."""
    return load_scaling()


def heldout_r2(path=None) -> dict[str, float]:
    """``{component: R^2}`` of a scaling file's held-out runs (``[statistics_heldout]``)."""
    path = SCALING_FILE if path is None else Path(path)
    stats = _load_raw(path)["statistics_heldout"]
    return {c: float(stats[f"{c}_r2"]) for c in COMPONENTS}


def controller_scaling(path=None, min_heldout_r2: float | None = None) -> IdentifiedScaling:
    """The scaling the controllers use: a file's identified functions that pass validation.

    A component (``K_fx``, ``K_fy``, ``K_m``) whose held-out R^2 (:func:`heldout_r2`, the fit's
    prediction of steady states it was not fitted to) is below ``min_heldout_r2`` explains none of
    the plant's behaviour and is replaced by the printed form (11)-(13), ``K = 1``
    (:meth:`IdentifiedScaling.with_unit`); the others are kept as identified. ``min_heldout_r2``
    defaults to ``[controller_scaling] min_heldout_r2`` of ``data/experiment.toml`` (0.5); 0 keeps
    every component. On the shipped files this replaces Table I's ``K_m`` (held-out R^2 0.016)
    and nothing of the slender-body variant's (docs/design.md, decision 12).

    Parameters
    ----------
    path : path-like, optional
        A scaling file (default ``data/scaling.toml``).
    min_heldout_r2 : float in [0, 1], optional
    """
    if min_heldout_r2 is None:
        from fishlab.settings import ExperimentConfig

        min_heldout_r2 = ExperimentConfig.default().scaling_min_heldout_r2
    if not 0.0 <= min_heldout_r2 <= 1.0:
        raise ValueError(f"controller_scaling: min_heldout_r2 = {min_heldout_r2!r} must be in [0, 1]")
    path = SCALING_FILE if path is None else Path(path)
    return _controller_scaling(path.resolve(), float(min_heldout_r2))


@functools.cache
def _controller_scaling(path: Path, min_heldout_r2: float) -> IdentifiedScaling:
    scaling = load_scaling(path)
    failed = [c for c, r2 in heldout_r2(path).items() if r2 < min_heldout_r2]
    return scaling.with_unit(*failed) if failed else scaling


def variant_robot(variant: str, robot: RobotParams | None = None) -> RobotParams:
    """The robot variant ``variant`` (a key of :data:`VARIANTS`) of ``robot`` (default Table I)."""
    if variant not in VARIANTS:
        raise ValueError(f"unknown robot variant {variant!r} (expected one of {sorted(VARIANTS)})")
    robot = RobotParams.paper() if robot is None else robot
    return getattr(robot, VARIANTS[variant][0])()


def variant_scaling_file(variant: str | None) -> Path:
    """The scaling file of a variant: ``data/scaling_<variant>.toml`` (None: ``data/scaling.toml``)."""
    if variant is None:
        return SCALING_FILE
    if variant not in VARIANTS:
        raise ValueError(f"unknown robot variant {variant!r} (expected one of {sorted(VARIANTS)})")
    return data_path(f"scaling_{variant}.toml")


def is_shipped_data(path: Path) -> bool:
    """Whether ``path`` lies in the shipped data folder."""
    try:
        Path(path).resolve().relative_to(DATA_DIR.resolve())
    except ValueError:
        return False
    return True


def write_scaling(path=None, robot: RobotParams | None = None, variant: str | None = None,
                  quick: bool = False, command: str | None = None,
                  progress: bool = False) -> str:  # fmt: skip
    """Identify the scaling from scratch and write the file; returns its text.

    Parameters
    ----------
    path : path-like or None
        Where to write. None: the shipped file, ``data/scaling.toml`` or
        :func:`variant_scaling_file` of ``variant``, allowed only for the shipped robot
        (``data/robot.toml``) on the full grid. Any other path must lie outside the data folder:
        the shipped files are written only by ``python -m fishlab.scaling --write [--variant]``.
    robot : RobotParams or None
        Default Table I (``data/robot.toml``); with ``variant`` the robot is
        :func:`variant_robot` of it.
    quick : bool
        The coarse grids (:func:`default_grid`, :func:`heldout_grid` with ``coarse=True``: 72 and
        36 runs) instead of the full ones (480 and 288).
    command : str or None
        The command line recorded in the file (see :func:`scaling_toml`).
    progress : bool
        Progress bars over the plant runs on stderr.

    Raises
    ------
    ValueError
        On a path into the data folder other than the shipped run's own file.
    """
    base = RobotParams.paper() if robot is None else robot
    robot = base if variant is None else variant_robot(variant, base)
    shipped = variant_scaling_file(variant)
    if path is None:
        if quick or Path(base.source).resolve() != data_path("robot.toml").resolve():
            raise ValueError("write_scaling: give a path; only the full identification of data/robot.toml "
                             f"writes the shipped {shipped.name}")  # fmt: skip
        path = shipped
    elif is_shipped_data(Path(path)):
        raise ValueError(f"write_scaling: {path} lies in the shipped data folder {DATA_DIR}; write elsewhere")
    grid = default_grid(robot, coarse=quick)
    tol = 1e-7
    fit, runs = identify_scaling(robot, grid, tol, progress=progress)
    scaling = fit.scaling(robot)
    held_pairs = heldout_grid(robot, coarse=quick).pairs(robot)
    held = [ScalingRun(p, plant_steady_state(robot, p, tol))
            for p in _progress(held_pairs, progress, "scaling: plant runs (held out)")]  # fmt: skip
    train, heldout = evaluate_fit(runs, robot, scaling), evaluate_fit(held, robot, scaling)
    text = scaling_toml(fit, robot, grid, tol, train, heldout, variant=variant, command=command)
    Path(path).write_text(text)
    return text
