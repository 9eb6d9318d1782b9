"""The identification protocol of section IV-A as an open-loop controller, for a live session.

:class:`IdentificationProtocol` plays the experiments of an
:class:`~fishlab.identification.design.IdentificationDesign` one command per ``t_s`` (one fin
beat): each fin setting of :func:`~fishlab.identification.design.design_grid` (one fin beating,
the other still at ``gamma_0``) for ``settle_beats + average_beats`` beats, then both fins still
for ``coast_beats`` beats (the robot coasts). It ignores the measured state and the reference, so
:class:`fishlab.hardware.live.Session` records exactly the log
:func:`fishlab.identification.identify.identify_session` needs::

    protocol = IdentificationProtocol(robot)
    result = Session(protocol, robot=robot, port="/dev/ttyUSB0", camera=camera).run(protocol.duration)

Unlike :func:`fishlab.identification.sessions.simulate_session`, the fins stop at a beat boundary
(commands change once per ``t_s``), not at the end of the fast stroke.
"""

from __future__ import annotations

import math

import numpy as np

from fishlab.control.common import FinCommand
from fishlab.identification.design import IdentificationDesign, design_grid
from fishlab.params import RobotParams
from fishlab.reference import ReferenceSample

__all__ = ["IdentificationProtocol"]


class IdentificationProtocol:
    """Open-loop :class:`~fishlab.control.common.Controller` playing the identification protocol.

    Parameters
    ----------
    robot : RobotParams
        Its fin-beat period must equal ``sample_time`` (one command per beat, section IV-B).
    design : IdentificationDesign, optional
        Default ``data/identification.toml``.
    grid : list of (side, gamma_A rad, zeta), optional
        Default :func:`~fishlab.identification.design.design_grid`, repeated ``design.repeats``
        times.
    sample_time : float
        ``t_s`` in s.

    Attributes
    ----------
    schedule : list of FinCommand
        One command per step; after it ends the fins stay still (:attr:`finished`).
    duration : float
        ``len(schedule) * sample_time`` in s: run the session at least this long.
    """

    def __init__(self, robot: RobotParams, design: IdentificationDesign | None = None, grid=None,
                 sample_time: float = 1.0):  # fmt: skip
        design = IdentificationDesign.default() if design is None else design
        if not (math.isfinite(sample_time) and abs(sample_time - robot.period) < 1e-9):
            raise ValueError(f"IdentificationProtocol: sample_time = {sample_time!r} s must equal the "
                             f"fin-beat period {robot.period} s (one command per beat)")  # fmt: skip
        if grid is None:
            grid = [g for _ in range(design.repeats) for g in design_grid(robot, design)]
        schedule = []
        for side, gamma_A, zeta in grid:
            if side not in ("right", "left"):
                raise ValueError(f"IdentificationProtocol: side = {side!r} must be 'right' or 'left'")
            robot.check_beat(robot.beat(gamma_A, zeta), f"identification {side} fin")
            active = FinCommand(gamma_A, 0.0, zeta) if side == "right" else FinCommand(0.0, gamma_A, zeta)
            schedule += [active] * (design.settle_beats + design.average_beats)
            schedule += [FinCommand.neutral()] * design.coast_beats
        if not schedule:
            raise ValueError("IdentificationProtocol: empty grid")
        self.robot = robot
        self.design = design
        self.sample_time = float(sample_time)
        self.schedule = schedule
        self.duration = len(schedule) * self.sample_time
        self._k = 0

    @property
    def finished(self) -> bool:
        """True once every command of the schedule has been given."""
        return self._k >= len(self.schedule)

    def reset(self) -> None:
        """Start the schedule again."""
        self._k = 0

    def step(self, t: float, measured_state: np.ndarray, reference: ReferenceSample) -> FinCommand:
        """The next command of the schedule (fins still once it has ended); ignores its inputs."""
        if self.finished:
            return FinCommand.neutral()
        command = self.schedule[self._k]
        self._k += 1
        return command
