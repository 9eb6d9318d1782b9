"""The interface both controllers share, so the simulator and a live session can use either."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from fishlab.model import BeatPair
from fishlab.params import ParameterError, RobotParams
from fishlab.reference import ReferenceSample

__all__ = ["Controller", "FinCommand"]


@dataclass(frozen=True)
class FinCommand:
    """One control step's fin-beat parameters (the bias and period stay fixed).

    Attributes
    ----------
    gamma_AR, gamma_AL : float
        Right and left amplitudes in rad.
    zeta : float
        Common power-to-recovery ratio ``zeta_f`` (> 0).
    solve_time : float
        Wall-clock seconds the controller spent on this step (for the solve-time metric).
    """

    gamma_AR: float
    gamma_AL: float
    zeta: float
    solve_time: float = 0.0

    def __post_init__(self):
        for name in ("gamma_AR", "gamma_AL", "zeta", "solve_time"):
            value = getattr(self, name)
            if not isinstance(value, int | float) or not math.isfinite(value):
                raise ParameterError(f"FinCommand.{name} = {value!r} must be a finite number")
        if self.gamma_AR < 0 or self.gamma_AL < 0:
            raise ParameterError("FinCommand amplitudes must be >= 0 rad")
        if self.zeta <= 0:
            raise ParameterError(f"FinCommand.zeta = {self.zeta!r} must be > 0")

    def beats(self, robot: RobotParams) -> BeatPair:
        """The fin beats this command asks for, with the robot's fixed bias and period."""
        return BeatPair(robot.beat(self.gamma_AR, self.zeta), robot.beat(self.gamma_AL, self.zeta))

    @classmethod
    def neutral(cls) -> FinCommand:
        """Fins still (zero amplitude)."""
        return cls(0.0, 0.0, 1.0)


class Controller(Protocol):
    """What the simulator and the live session call once per control sample ``t_s``."""

    def reset(self) -> None:
        """Forget internal state (integrators, auxiliary system)."""
        ...

    def step(self, t: float, measured_state: np.ndarray, reference: ReferenceSample) -> FinCommand:
        """Fin command for the next fin beat.

        ``t`` in s; ``measured_state = (X, Y, psi, v_cx, v_cy, omega_z)`` as estimated (never the
        true state); ``reference`` the reference sample at ``t``.
        """
        ...
