"""Periodic steady states of the plant over grids of fin-beat patterns (step 1 of the identification).

:class:`ScalingGrid` lists the fin-beat pairs (both fins share ``zeta``, as the allocation
commands them); :func:`steady_state` simulates one pair from rest, beat by beat, to its periodic
steady state; :func:`beat_average` is the body velocity averaged over one beat of a trajectory.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from fishlab.model import BeatPair, Trajectory, simulate_plant
from fishlab.params import RobotParams

__all__ = ["ScalingGrid", "SteadyState", "Simulator", "beat_average", "steady_state", "plant_steady_state",
           "default_grid", "heldout_grid", "GRID_RATIOS", "HELDOUT_RATIOS"]  # fmt: skip


# --- grids -------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ScalingGrid:
    """Fin-beat pairs used to identify (or test) the scaling functions.

    Attributes
    ----------
    amplitudes : tuple of float
        Right-fin amplitudes ``gamma_AR`` in rad (each > 0).
    zetas : tuple of float
        Shared ``zeta`` values (each != 1: at ``zeta = 1`` the averaged forces vanish).
    ratios : tuple of float
        Left/right amplitude ratios ``gamma_AL / gamma_AR`` in [0, 1]: 0 is single-fin turning,
        1 the symmetric two-fin run (only ``K_fx`` is excited), values between are unequal
        two-fin runs (turning while swimming).
    """

    amplitudes: tuple[float, ...]
    zetas: tuple[float, ...]
    ratios: tuple[float, ...]

    def __post_init__(self):
        for name in ("amplitudes", "zetas", "ratios"):
            values = getattr(self, name)
            if len(values) == 0 or not all(math.isfinite(v) for v in values):
                raise ValueError(f"ScalingGrid.{name} must be a non-empty tuple of finite numbers")
        if min(self.amplitudes) <= 0:
            raise ValueError("ScalingGrid.amplitudes must be > 0 rad (gamma_A = 0 carries no force)")
        if min(self.zetas) <= 0 or any(abs(z - 1.0) < 1e-9 for z in self.zetas):
            raise ValueError("ScalingGrid.zetas must be > 0 and != 1 (the averaged forces vanish at 1)")
        if not all(0.0 <= r <= 1.0 for r in self.ratios):
            raise ValueError("ScalingGrid.ratios must lie in [0, 1]")

    def pairs(self, robot: RobotParams) -> list[BeatPair]:
        """All pairs, amplitude-major, with the robot's bias ``gamma_0`` and period."""
        out = []
        for gA in self.amplitudes:
            for z in self.zetas:
                for ratio in self.ratios:
                    right = robot.beat(gA, z)
                    left = robot.beat(ratio * gA, z if ratio > 0 else 1.0)
                    robot.check_beat(right, "right fin")
                    robot.check_beat(left, "left fin")
                    out.append(BeatPair(right, left))
        return out

    @property
    def size(self) -> int:
        """Number of pairs."""
        return len(self.amplitudes) * len(self.zetas) * len(self.ratios)


def _zeta_levels(robot: RobotParams, steps: int, offset: float = 0.0) -> tuple[float, ...]:
    """``zeta`` log-spaced symmetrically about 1: ``zeta_max**(+-(k + offset)/steps)``."""
    top = math.log(robot.zeta_max)
    ks = [k + offset for k in range(1, steps + 1) if (k + offset) <= steps]
    up = [math.exp(top * k / steps) for k in ks]
    return tuple([1.0 / z for z in reversed(up)] + up)


#: Left/right amplitude ratios of the full identification grid: both fins beating with
#: independent amplitudes and a common zeta, as the allocation (39) commands them. Patterns with
#: the left fin the larger are the mirror images of these: the plant is mirror-symmetric
#: (``tests/test_scaling.py``), so they give the same equilibrium equations and add nothing.
GRID_RATIOS: tuple[float, ...] = (0.0, 0.25, 0.5, 0.75, 1.0)

#: Ratios of the held-out patterns: half-way between the grid's, and its ends.
HELDOUT_RATIOS: tuple[float, ...] = (0.0, 0.125, 0.375, 0.625, 0.875, 1.0)


def default_grid(robot: RobotParams, coarse: bool = False) -> ScalingGrid:
    """The identification grid.

    Full: ``gamma_A`` = 5, 10, ..., 40 deg (scaled to the robot's ``gamma_A,max``), 12 values of
    ``zeta`` log-spaced in ``[1/3.5, 3.5]`` (``3.5**(+-k/6)``, so the nearest to 1 are 0.81 and
    1.23), ratios :data:`GRID_RATIOS` (0, 0.25, 0.5, 0.75, 1): 480 runs. Coarse (fast mode): 4
    amplitudes, 6 ``zeta``, ratios 0, 0.5, 1.
    """
    n_amp, n_zeta = (4, 3) if coarse else (8, 6)
    amps = tuple(robot.amplitude_max * k / n_amp for k in range(1, n_amp + 1))
    return ScalingGrid(amps, _zeta_levels(robot, n_zeta), (0.0, 0.5, 1.0) if coarse else GRID_RATIOS)


def heldout_grid(robot: RobotParams, coarse: bool = False) -> ScalingGrid:
    """Patterns that lie between the full grid's nodes (never used for fitting).

    ``gamma_A`` = 7.5, 17.5, 27.5, 37.5 deg (scaled to ``gamma_A,max``), ``zeta`` half-way (in
    ``ln zeta``) between the grid's levels, ratios :data:`HELDOUT_RATIOS` (half-way between the
    grid's, and 0 and 1): 288 runs. Coarse (quick runs): 17.5 and 37.5 deg, the 6 ``zeta``
    half-way between the coarse grid's, ratios 0, 0.375, 1: 36 runs.
    """
    if coarse:
        amps = tuple(robot.amplitude_max * f for f in (0.4375, 0.9375))
        return ScalingGrid(amps, _zeta_levels(robot, 3, offset=-0.5), (0.0, 0.375, 1.0))
    amps = tuple(robot.amplitude_max * f for f in (0.1875, 0.4375, 0.6875, 0.9375))
    zetas = _zeta_levels(robot, 6, offset=-0.5)
    return ScalingGrid(amps, zetas, HELDOUT_RATIOS)


# --- periodic steady state ------------------------------------------------------------------------
def beat_average(trajectory: Trajectory, t_start: float, period: float) -> np.ndarray:
    """Body velocity ``(v_cx, v_cy, omega_z)`` averaged over ``[t_start, t_start + period]``.

    Trapezoidal rule over the trajectory's own samples (m/s, m/s, rad/s).
    """
    if not period > 0:
        raise ValueError("beat_average: period must be > 0 s")
    t = trajectory.t
    mask = (t >= t_start - 1e-9) & (t <= t_start + period + 1e-9)
    if mask.sum() < 2:
        raise ValueError(f"beat_average: fewer than 2 samples in [{t_start}, {t_start + period}] s")
    return np.trapezoid(trajectory.x[mask, 3:], t[mask], axis=0) / (t[mask][-1] - t[mask][0])


@dataclass(frozen=True)
class SteadyState:
    """A periodic steady state.

    Attributes
    ----------
    velocity : ndarray, shape (3,)
        Cycle-averaged body velocity over the last beat (m/s, m/s, rad/s).
    start_velocity : ndarray, shape (3,)
        Body velocity at the start of the last beat.
    beats : int
        Beats simulated from rest.
    change : float
        Last cycle-to-cycle change of the beat-start velocity (max norm, SI units).
    """

    velocity: np.ndarray
    start_velocity: np.ndarray
    beats: int
    change: float


Simulator = Callable[[RobotParams, list, np.ndarray], Trajectory]


def steady_state(
    robot: RobotParams,
    pair: BeatPair,
    simulator: Simulator = simulate_plant,
    tol: float = 1e-7,
    max_beats: int = 400,
) -> SteadyState:
    """Simulate ``pair`` from rest, one beat at a time, to its periodic steady state.

    Parameters
    ----------
    robot : RobotParams
    pair : BeatPair
        Held constant every beat.
    simulator : callable
        ``simulator(robot, beats, state0) -> Trajectory``; :func:`fishlab.model.simulate_plant`
        by default (any model with that signature, e.g. the averaged model with a known scaling).
    tol : float
        Convergence threshold on the beat-start body velocity, max over the three components,
        between consecutive beats (m/s and rad/s).
    max_beats : int

    Returns
    -------
    SteadyState

    Raises
    ------
    ValueError
        On a bad tolerance or beat count. ``RuntimeError`` if not converged within ``max_beats``.
    """
    if not isinstance(pair, BeatPair):
        raise ValueError(f"steady_state: pair must be a BeatPair, got {type(pair).__name__}")
    if not tol > 0 or max_beats < 2:
        raise ValueError("steady_state: tol must be > 0 and max_beats >= 2")
    x = np.zeros(6)
    change = math.inf
    for beat in range(1, max_beats + 1):
        traj = simulator(robot, [pair], x)
        x_next = traj.final
        change = float(np.max(np.abs(x_next[3:] - x[3:])))
        if change < tol:
            return SteadyState(beat_average(traj, traj.t[0], pair.period), x[3:].copy(), beat, change)
        # keep the pose bounded: only the body velocities define the steady state
        x = np.concatenate([[0.0, 0.0, 0.0], x_next[3:]])
    raise RuntimeError(
        f"steady_state: no periodic steady state within {max_beats} beats "
        f"(last change {change:.3g} > tol {tol:.3g}) for {pair}"
    )


@functools.lru_cache(maxsize=4096)
def plant_steady_state(robot: RobotParams, pair: BeatPair, tol: float = 1e-7) -> SteadyState:
    """:func:`steady_state` of the plant, cached per (robot, pair, tol) within a process."""
    return steady_state(robot, pair, simulate_plant, tol)

