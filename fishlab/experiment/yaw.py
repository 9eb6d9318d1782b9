"""Yaw authority of rowing fins: a study beyond the paper (notebook 08).

With Table I's yaw inertia ``J3 = J_bz - J_az = 4.53e-4 kg m^2`` the plant's yaw (eq. 7, 8) is
nearly quasi-static within a fin beat: the body's quadratic yaw damping ``C_M omega|omega|``
balances the fin moment ``M(t)`` quickly (time constant ``J3 / (2 C_M |omega|)``, 27 ms at
1 rad/s, about 66 ms at the beat's RMS rate), so ``omega(t) ~ sign(M) sqrt(|M| / C_M)``. For a
fin rotating in still water ``M ~ k gdot|gdot|``, hence ``omega ~ sqrt(k / C_M) gdot``, whose
cycle average is zero for any ``zeta``: the body wags but hardly turns on average, whereas the
averaged model (10) with K = 1 (eq. 13) predicts a definite turn rate. A larger ``J3`` (e.g. the
slender-body estimate of :meth:`fishlab.params.RobotParams.with_slender_body_yaw_inertia`)
filters the wag and restores the average.

Functions: :func:`within_beat_yaw` (one steady-state beat), :func:`yaw_ratio_sweep` (plant mean
``omega`` over the averaged model's as ``J3`` is scaled), :func:`scaling_statistics` (fit
statistics of a scaling file), :func:`variant_comparison` (closed loop on a robot variant) with
:func:`comparison_rows` (tabulated by :func:`fishlab.viz.tables.comparison_markdown`, drawn by
:func:`fishlab.viz.yaw.plot_comparison_trials`). The single-fin pattern of the study is
:meth:`fishlab.model.BeatPair.single`. SI units, radians.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fishlab.experiment.simulation import Experiment, compare
from fishlab.fins import fin_rate
from fishlab.model import BeatPair, simulate_plant
from fishlab.params import RobotParams
from fishlab.scaling import averaged_equilibrium, load_scaling, plant_steady_state

__all__ = [
    "BeatYaw",
    "YawSweep",
    "robot_with_j3",
    "within_beat_yaw",
    "yaw_ratio_sweep",
    "scaling_statistics",
    "variant_comparison",
    "comparison_rows",
]


def robot_with_j3(robot: RobotParams, multiplier: float) -> RobotParams:
    """``robot`` with ``J3`` multiplied by ``multiplier`` (> 0) through ``J_az`` (kg m^2).

    ``J_az = J_bz - multiplier * J3``; everything else, including ``C_M``, is unchanged.
    """
    if not (math.isfinite(multiplier) and multiplier > 0):
        raise ValueError(f"robot_with_j3: multiplier = {multiplier!r} must be a finite number > 0")
    return robot.with_values(added_inertia=robot.body_inertia - multiplier * robot.J3)


@dataclass(frozen=True)
class BeatYaw:
    """One beat of the plant's periodic steady state.

    Attributes
    ----------
    t : ndarray (n,)
        Time into the beat in s.
    omega : ndarray (n,)
        Yaw rate ``omega_z`` in rad/s.
    fin_rate : ndarray (n,)
        Right fin's rate ``gdot`` in rad/s (eq. 9).
    J3, moment_coef : float
        The robot's ``J3`` (kg m^2) and ``C_M`` (kg m^2).
    """

    t: np.ndarray
    omega: np.ndarray
    fin_rate: np.ndarray
    J3: float
    moment_coef: float

    def _mean(self, y) -> float:
        return float(np.trapezoid(y, self.t) / (self.t[-1] - self.t[0]))

    @property
    def mean_omega(self) -> float:
        """Cycle average of ``omega`` in rad/s."""
        return self._mean(self.omega)

    @property
    def rms_omega(self) -> float:
        """RMS of ``omega`` over the beat in rad/s."""
        return math.sqrt(self._mean(self.omega**2))

    @property
    def rate_correlation(self) -> float:
        """Correlation coefficient of ``omega(t)`` and ``gdot(t)`` over the beat (time-weighted)."""
        w, g = self.omega - self.mean_omega, self.fin_rate - self._mean(self.fin_rate)
        return self._mean(w * g) / math.sqrt(self._mean(w * w) * self._mean(g * g))

    @property
    def rate_gain(self) -> float:
        """Least-squares ``c`` of ``omega(t) ~ c gdot(t)`` (dimensionless)."""
        return self._mean(self.omega * self.fin_rate) / self._mean(self.fin_rate**2)

    @property
    def damping_time_constant(self) -> float:
        """``J3 / (2 C_M omega_rms)`` in s: the yaw damping's time constant at the beat's RMS rate."""
        return self.J3 / (2.0 * self.moment_coef * self.rms_omega)


def within_beat_yaw(robot: RobotParams, pair: BeatPair) -> BeatYaw:
    """The plant's yaw over one beat of its periodic steady state under ``pair`` (eq. 7-9).

    The steady state comes from :func:`fishlab.scaling.plant_steady_state`; the beat is then
    re-simulated from the beat-start velocity to record every RK4 step.
    """
    steady = plant_steady_state(robot, pair)
    traj = simulate_plant(robot, [pair], np.concatenate([[0.0, 0.0, 0.0], steady.start_velocity]))
    t = traj.t - traj.t[0]
    return BeatYaw(t, traj.x[:, 5].copy(), fin_rate(t, pair.right), robot.J3, robot.moment_coef)


@dataclass(frozen=True)
class YawSweep:
    """Mean yaw rate of the plant and of the averaged model (K = 1) as ``J3`` is scaled.

    Attributes
    ----------
    multipliers : ndarray (m,)
        ``J3 / J3_TableI``.
    J3 : ndarray (m,)
        kg m^2.
    plant_omega : ndarray (m,)
        The plant's cycle-averaged steady yaw rate in rad/s.
    averaged_omega : ndarray (m,)
        The averaged model's (eq. 10, K = 1) equilibrium yaw rate in rad/s.
    """

    multipliers: np.ndarray
    J3: np.ndarray
    plant_omega: np.ndarray
    averaged_omega: np.ndarray

    @property
    def ratio(self) -> np.ndarray:
        """``plant_omega / averaged_omega`` (the K_m a perfect scaling would need at this pattern)."""
        return self.plant_omega / self.averaged_omega


def yaw_ratio_sweep(robot: RobotParams, pair: BeatPair, multipliers) -> YawSweep:
    """Steady yaw of the plant vs the averaged model (K = 1) for ``J3`` scaled by ``multipliers``.

    Raises ``ValueError`` if the averaged model does not turn under ``pair`` (no ratio).
    """
    mult = np.asarray(multipliers, dtype=float)
    if mult.ndim != 1 or mult.size == 0:
        raise ValueError("yaw_ratio_sweep: multipliers must be a non-empty 1-D sequence")
    robots = [robot_with_j3(robot, float(k)) for k in mult]
    plant = np.array([plant_steady_state(r, pair).velocity[2] for r in robots])
    avg = np.array([averaged_equilibrium(r, pair)[2] for r in robots])
    if np.any(np.abs(avg) < 1e-9):
        raise ValueError("yaw_ratio_sweep: the averaged model does not turn under this pattern")
    return YawSweep(mult, np.array([r.J3 for r in robots]), plant, avg)


def scaling_statistics(path) -> dict[str, dict[str, float]]:
    """``{"train": {...}, "heldout": {...}}`` fit statistics of a scaling file.

    The file is validated with :func:`fishlab.scaling.load_scaling` first (``ParameterError``
    on a bad file); the keys are those of :func:`fishlab.scaling.evaluate_fit`.
    """
    path = Path(path)
    load_scaling(path)
    with path.open("rb") as fh:
        raw = tomllib.load(fh)
    return {
        "train": {k: float(v) for k, v in raw["statistics_train"].items()},
        "heldout": {k: float(v) for k, v in raw["statistics_heldout"].items()},
    }


def variant_comparison(robot: RobotParams, scaling, trials: int, duration: float | None = None,
                       seed: int = 0, progress: bool = False) -> dict[str, Experiment]:  # fmt: skip
    """Closed loop on ``robot`` (controller model = plant): backstepping with ``scaling``,
    backstepping with K = 1, PID;
    ``trials`` seeded trials each (:func:`~fishlab.experiment.simulation.compare`).

    Returns ``{"identified": Experiment(backstepping, pid), "unit": Experiment(backstepping)}``.
    """
    kwargs = {"trials": trials, "seed": seed, "progress": progress, "robot": robot, "duration": duration}
    return {
        "identified": compare(("backstepping", "pid"), scaling=scaling, label="identified K", **kwargs),
        "unit": compare(("backstepping",), scaling="unit", label="K = 1", **kwargs),
    }


def comparison_rows(experiments: dict[str, Experiment]) -> list[dict]:
    """One row per (controller, scaling) of :func:`variant_comparison`'s result.

    Keys: ``controller``, ``scaling``, ``trials`` and the metrics of
    :meth:`fishlab.experiment.simulation.Experiment.summary` plus ``steady_state_orientation_error_deg``.
    """
    rows = []
    for key, exp in experiments.items():
        summary = exp.summary()
        for name in exp.controllers:
            scaling = "-" if name == "pid" else ("identified (variant)" if key == "identified" else "K = 1")
            rows.append({"controller": name, "scaling": scaling, "trials": len(exp.trials[name]),
                         **summary[name],
                         "steady_state_orientation_error_deg": exp.steady_state_orientation_error_deg(name)})
    return rows  # fmt: skip
