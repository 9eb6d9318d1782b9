"""The interface both controllers share, so the simulator and a live session can use either."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from fishlab.model import BeatPair
from fishlab.params import FinBeat, ParameterError, RobotParams
from fishlab.reference import ReferenceSample

__all__ = ["Controller", "FinCommand"]


@dataclass(frozen=True)
class FinCommand:
    """One control step's fin-beat parameters (the period stays fixed; the bias too, unless set).

    Attributes
    ----------
    gamma_AR, gamma_AL : float
        Right and left amplitudes in rad.
    zeta : float
        Common power-to-recovery ratio ``zeta_f`` (> 0).
    solve_time : float
        Wall-clock seconds the controller spent on this step (for the solve-time metric).
    gamma0R, gamma0L : float or None
        Biases in rad, set only by the free-bias allocation (beyond the paper); None: the
        robot's fixed bias.
    """

    gamma_AR: float
    gamma_AL: float
    zeta: float
    solve_time: float = 0.0
    gamma0R: float | None = None
    gamma0L: float | None = None

    def __post_init__(self):
        for name in ("gamma_AR", "gamma_AL", "zeta", "solve_time"):
            value = getattr(self, name)
            if not isinstance(value, int | float) or not math.isfinite(value):
                raise ParameterError(f"FinCommand.{name} = {value!r} must be a finite number")
        for name in ("gamma0R", "gamma0L"):
            value = getattr(self, name)
            if value is not None and (not isinstance(value, int | float) or not 0.0 <= value <= math.pi):
                raise ParameterError(f"FinCommand.{name} = {value!r} must be None or in [0, pi] rad")
        if self.gamma_AR < 0 or self.gamma_AL < 0:
            raise ParameterError("FinCommand amplitudes must be >= 0 rad")
        if self.zeta <= 0:
            raise ParameterError(f"FinCommand.zeta = {self.zeta!r} must be > 0")

    def beats(self, robot: RobotParams) -> BeatPair:
        """The fin beats this command asks for, with the robot's period and, unless the command sets
        them, its fixed bias."""
        if self.gamma0R is None and self.gamma0L is None:
            return BeatPair(robot.beat(self.gamma_AR, self.zeta), robot.beat(self.gamma_AL, self.zeta))
        bias_r = robot.gamma0 if self.gamma0R is None else self.gamma0R
        bias_l = robot.gamma0 if self.gamma0L is None else self.gamma0L
        return BeatPair(FinBeat(bias_r, self.gamma_AR, robot.period, self.zeta),
                        FinBeat(bias_l, self.gamma_AL, robot.period, self.zeta))  # fmt: skip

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
