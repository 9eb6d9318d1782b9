"""The identification protocol's settings, ``data/identification.toml`` (section IV-A).

:class:`IdentificationDesign` holds the fin-setting grid, the lengths of each experiment and the
analysis settings (SI units, radians); :func:`design_grid` expands the grid for a robot.
:data:`PARAMETERS` is the order of the identified parameter vector ``theta`` and
:func:`robot_with_theta` puts such a vector into a :class:`~fishlab.params.RobotParams`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from fishlab.config import Bound, check_bounds, schema_keys
from fishlab.params import ParameterError, RobotParams, data_path, load_toml_table

__all__ = [
    "PARAMETERS",
    "SHORT_AVERAGE_BEATS",
    "SHORT_BOOTSTRAP",
    "SHORT_REPEATS",
    "IdentificationDesign",
    "design_grid",
    "robot_with_theta",
]

#: Identified parameters, in the order of the parameter vector ``theta``.
PARAMETERS = ("drag_coef", "lift_coef", "moment_coef", "normal_force_coef")

_DESIGN_SCHEMA = {
    "protocol": {
        "amplitude_min_deg": "amplitude_min",
        "amplitude_max_deg": "amplitude_max",
        "amplitude_count": "amplitude_count",
        "zeta_count": "zeta_count",
        "settle_beats": "settle_beats",
        "average_beats": "average_beats",
        "coast_beats": "coast_beats",
        "repeats": "repeats",
    },
    "analysis": {
        "epsilon": "epsilon",
        "coast_skip": "coast_skip",
        "coast_end_margin": "coast_end_margin",
        "iterations": "iterations",
        "bootstrap": "bootstrap",
        "seed": "seed",
    },
}
_INT_FIELDS = ("amplitude_count", "zeta_count", "settle_beats", "average_beats", "coast_beats", "repeats",
               "iterations", "bootstrap", "seed")  # fmt: skip
# Plausibility bounds in the file's units (checked by default() after the integer checks and
# __post_init__): amplitudes within the link's 90 deg, counts an identification run can afford.
_DESIGN_BOUNDS = {
    "amplitude_min": Bound(0, 90, "deg", lo_open=True), "amplitude_max": Bound(0, 90, "deg", lo_open=True),
    **{k: Bound(1, 100, integer=True) for k in ("amplitude_count", "zeta_count", "repeats")},
    **{k: Bound(1, 1000, integer=True) for k in ("settle_beats", "average_beats", "coast_beats")},
    "epsilon": Bound(0, 10, "s", lo_open=True), "coast_skip": Bound(0, 60, "s", lo_open=True),
    "coast_end_margin": Bound(0, 60, "s", lo_open=True), "iterations": Bound(1, 10000, integer=True),
    "bootstrap": Bound(1, 100000, integer=True), "seed": Bound(0, 2**63, integer=True),
}  # fmt: skip

#: The shorter protocol of fast mode (``FISHLAB_FAST=1``: tests, notebook runs under nbval,
#: ``--fast``) and of the committed sample log: at most this many steady-turning beats averaged,
#: grid repetitions and bootstrap resamples (:meth:`IdentificationDesign.shortened`). Run
#: lengths chosen for speed, not physics, so they live here and not in ``data/identification.toml``.
SHORT_AVERAGE_BEATS = 6
SHORT_REPEATS = 1
SHORT_BOOTSTRAP = 60


@dataclass(frozen=True)
class IdentificationDesign:
    """Experiment design and analysis settings (``data/identification.toml``); SI, radians.

    See the TOML file for the meaning of each field; :meth:`shortened` gives the fast-mode
    protocol.
    """

    amplitude_min: float
    amplitude_max: float
    amplitude_count: int
    zeta_count: int
    settle_beats: int
    average_beats: int
    coast_beats: int
    repeats: int
    epsilon: float
    coast_skip: float
    coast_end_margin: float
    iterations: int
    bootstrap: int
    seed: int
    source: str = "<IdentificationDesign>"

    def __post_init__(self):
        def fail(key, value, bound):
            raise ParameterError(f"{self.source}: {key} = {value!r} {bound}")

        for name in _INT_FIELDS:
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool):
                fail(name, value, "must be an integer")
            if value < (0 if name == "seed" else 1):
                fail(name, value, "must be >= 1")
        if not 0.0 < self.amplitude_min <= self.amplitude_max:
            fail("amplitude_min_deg", math.degrees(self.amplitude_min), "must satisfy 0 < min <= max")
        for name in ("epsilon", "coast_skip", "coast_end_margin"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                fail(name, value, "must be > 0")

    @classmethod
    def default(cls, path=None) -> IdentificationDesign:
        """Load ``data/identification.toml`` (or ``path``)."""
        path = data_path("identification.toml") if path is None else Path(path)
        values = load_toml_table(path, _DESIGN_SCHEMA)
        raw = dict(values)
        for name in _INT_FIELDS:
            value = values[name]
            if value != int(value):
                raise ParameterError(f"{path}: {name} = {value!r} must be an integer")
            values[name] = int(value)
        values["amplitude_min"] = math.radians(values["amplitude_min"])
        values["amplitude_max"] = math.radians(values["amplitude_max"])
        design = cls(**values, source=str(path))
        check_bounds(path, raw, _DESIGN_BOUNDS, schema_keys(_DESIGN_SCHEMA))
        return design

    def shortened(self) -> IdentificationDesign:
        """The fast-mode protocol: at most :data:`SHORT_AVERAGE_BEATS` averaged beats,
        :data:`SHORT_REPEATS` repetitions of the grid and :data:`SHORT_BOOTSTRAP` bootstrap
        resamples; every other setting unchanged."""
        return replace(
            self,
            average_beats=min(self.average_beats, SHORT_AVERAGE_BEATS),
            repeats=min(self.repeats, SHORT_REPEATS),
            bootstrap=min(self.bootstrap, SHORT_BOOTSTRAP),
        )


def design_grid(robot: RobotParams, design: IdentificationDesign) -> list[tuple[str, float, float]]:
    """Fin settings of one repetition: ``(side, gamma_A [rad], zeta)`` for each active fin.

    Amplitudes linearly spaced over the design's range, zeta log-spaced over the robot's
    ``[zeta_min, zeta_max]``; every setting on the right fin and on the left fin.
    """
    amps = np.linspace(design.amplitude_min, design.amplitude_max, design.amplitude_count)
    zetas = np.geomspace(robot.zeta_min, robot.zeta_max, design.zeta_count)
    grid = []
    for side in ("right", "left"):
        for amp in amps:
            for zeta in zetas:
                beat = robot.beat(float(amp), float(zeta))
                robot.check_beat(beat, f"identification {side} fin")
                grid.append((side, float(amp), float(zeta)))
    return grid


def robot_with_theta(robot: RobotParams, theta) -> RobotParams:
    """``robot`` with the identified parameters set to ``theta`` (in :data:`PARAMETERS` order:
    ``C_D``, ``C_L`` dimensionless, ``C_M`` kg m^2, ``lambda`` dimensionless)."""
    return robot.with_values(**{k: float(v) for k, v in zip(PARAMETERS, theta, strict=True)})
