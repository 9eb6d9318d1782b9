"""The loop's decisions, one object for the simulation and the live session (docs/design.md, decision 13).

A :class:`LoopPolicy` is built from :class:`fishlab.settings.LoopOptions` (``[loop]`` of
``data/experiment.toml``) and the loop's timing. Both runners, :func:`fishlab.experiment.run_trial`
and the live :class:`fishlab.hardware.live.Session`, hand it every camera frame's time and observer
estimate and ask it the same questions, so ``[loop]`` means the same in simulation and on the
robot:

* **when a step is due, and what a late step does** (:meth:`LoopPolicy.step_due`): the steps are
  due at ``t_k = k t_s``. A step whose boundary has passed is taken at the first frame at or after
  it; it is *late* when that frame comes more than one frame period after the boundary. Only steps
  wholly missed (the first frame after ``t_k`` comes after ``t_{k+1}``) are skipped, never
  replayed: the latest boundary passed is the step taken.
* **the feedback the controller sees** (:meth:`LoopPolicy.feedback`): the observer's estimate at
  the step's frame (``"instantaneous"``), or its beat-averaged view: the mean of the estimates of
  the frames in ``(t - T_p, t]`` (one whole fin beat, whatever its phase) with the pose advanced
  from the frames' mean time ``t_m`` to ``t`` with the averaged velocities (``"beat_average"``:
  heading ``psi_m + omega (t - t_m)``, position along the averaged inertial velocity at the
  mid-heading), or the averaged velocities with the pose estimate at ``t``
  (``"beat_average_velocity"``).
* **whether the controller may act** (:attr:`LoopPolicy.ready`): only on a valid estimate (the
  observer past its warm-up after a reset, its last measured pose no older than ``max_gap``,
  ``data/observer.toml``); before that the fins stay still (the simulation commands neutral beats,
  the live session sends nothing: the robot's fins are still until its first command).
* **the heading branch**: the observer's heading is continuous (unwrapped); the controller gets
  it moved by a multiple of ``2 pi`` onto the branch nearest ``psi_r`` (the same physical heading).
* **when a command takes effect** (:meth:`LoopPolicy.effect`): it reaches the robot
  ``latency_s`` after the step; ``"on_arrival"`` restarts the fin beat at phase 0 on receipt (as
  the firmware does), ``"next_beat"`` waits for the next start on the robot's running beat grid.

The simulation takes its steps at the frames ``t = i / frame_rate`` of the camera model, the live
session at the frames it reads; on the simulated clock both see the same frame times, and the
same frames give the same commands (``tests/test_loop_policy.py`` checks it bitwise).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from fishlab.angles import wrap_angle
from fishlab.settings import LoopOptions

__all__ = ["LoopPolicy", "Step", "Effect"]

_EPS = 1e-9


@dataclass(frozen=True)
class Step:
    """A control step the policy says is due at a frame.

    Attributes
    ----------
    k : int
        The step's index: its boundary is ``t_k = k t_s``.
    boundary : float
        s, ``k t_s``.
    t : float
        s, the time of the frame it is taken at (``>= boundary``).
    late : bool
        The frame came more than one frame period after the boundary.
    skipped : int
        Steps wholly missed since the previous step taken (their boundaries passed with no frame
        between them and the next boundary); never replayed.
    """

    k: int
    boundary: float
    t: float
    late: bool
    skipped: int

    @property
    def delay(self) -> float:
        """s, ``t - boundary``."""
        return self.t - self.boundary


@dataclass(frozen=True)
class Effect:
    """When a command takes effect on the robot.

    Attributes
    ----------
    arrival : float
        s, when it reaches the robot (step time + latency).
    rule : {"on_arrival", "next_beat"}
        ``"on_arrival"``: the beat restarts at phase 0 at ``arrival``; ``"next_beat"``: at the first
        beat start ``>= arrival`` of the robot's running beat grid.
    """

    arrival: float
    rule: str


class LoopPolicy:
    """The loop's decisions (see the module docstring).

    Parameters
    ----------
    options : LoopOptions
        Default :meth:`LoopOptions.default` (``[loop]`` of ``data/experiment.toml``).
    control_period : float
        s, ``t_s``.
    beat_period : float
        s, ``T_p`` (the averaging window of the beat-averaged feedback).
    frame_rate : float
        Hz, the camera's: a step whose frame comes more than ``1 / frame_rate`` after its boundary
        is late.
    """

    def __init__(self, options: LoopOptions | None = None, control_period: float = 1.0,
                 beat_period: float = 1.0, frame_rate: float = 30.0):  # fmt: skip
        options = LoopOptions.default() if options is None else options
        if not isinstance(options, LoopOptions):
            raise ValueError(f"LoopPolicy: options must be a fishlab.settings.LoopOptions, got "
                             f"{type(options).__name__}")  # fmt: skip
        for name, value in (("control_period", control_period), ("beat_period", beat_period),
                            ("frame_rate", frame_rate)):  # fmt: skip
            if isinstance(value, bool) or not (isinstance(value, int | float) and math.isfinite(value)
                                               and value > 0):  # fmt: skip
                raise ValueError(f"LoopPolicy: {name} = {value!r} must be a finite number > 0")
        options.check_timing(control_period, beat_period)
        self.options = options
        self.control_period = float(control_period)
        self.beat_period = float(beat_period)
        self.frame_period = 1.0 / float(frame_rate)
        self._times: deque[float] = deque()
        self._rows: deque[np.ndarray] = deque()
        self._next_k = 0
        self._valid = False

    # --- state --------------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget the frames and restart the steps at ``k = 0``."""
        self.forget()
        self._next_k = 0

    def forget(self) -> None:
        """Forget the frames seen (the observer restarted, e.g. after the markers were lost)."""
        self._times.clear()
        self._rows.clear()
        self._valid = False

    @property
    def latency(self) -> float:
        """s, the options' ``latency_s``."""
        return self.options.latency_s

    # --- frames ---------------------------------------------------------------------------------
    def observe(self, t: float, estimate, valid: bool = True) -> None:
        """Record a frame at ``t`` (s) with the observer's estimate ``(X, Y, psi, v_cx, v_cy,
        omega_z)`` after it (None or NaN: no estimate yet) and whether the observer flags it valid.
        Frames come in time order."""
        if estimate is None:
            return
        row = np.asarray(estimate, dtype=float)
        if row.shape != (6,):
            raise ValueError(f"LoopPolicy.observe: the estimate must have 6 entries, got shape {row.shape}")
        if math.isnan(row[0]):
            return
        self._valid = bool(valid)
        self._times.append(float(t))
        self._rows.append(row.copy())
        horizon = float(t) - self.beat_period - self.frame_period  # older frames are never read again
        while self._times and self._times[0] <= horizon:
            self._times.popleft()
            self._rows.popleft()

    def observe_many(self, times, estimates, valid) -> None:
        """:meth:`observe` for each row of ``estimates`` (n, 6) at ``times`` (n,) with the
        observer's ``valid`` flags (n,)."""
        for t, row, ok in zip(times, estimates, valid, strict=True):
            self.observe(float(t), row, bool(ok))

    @property
    def ready(self) -> bool:
        """True when the controller may act: the latest frame observed has a valid estimate."""
        return bool(self._times) and self._valid

    # --- steps ------------------------------------------------------------------------------------
    def step_due(self, t: float) -> Step | None:
        """The step to take at a frame at ``t`` (s), or None when no boundary has passed since the
        last step. Calling it marks the step as taken (whether or not a command is then sent)."""
        k_now = math.floor((float(t) + _EPS) / self.control_period)
        if k_now < self._next_k:
            return None
        boundary = k_now * self.control_period
        late = float(t) - boundary > self.frame_period + _EPS
        step = Step(k=k_now, boundary=boundary, t=float(t), late=late, skipped=k_now - self._next_k)
        self._next_k = k_now + 1
        return step

    def boundary(self, k: int) -> float:
        """s, the boundary ``k t_s`` of step ``k``."""
        return k * self.control_period

    # --- feedback -----------------------------------------------------------------------------------
    def feedback(self, t: float, psi_r: float) -> np.ndarray:
        """What the controller is given at ``t`` (s): the feedback view of the frames observed up
        to ``t`` (module docstring), the heading on the branch nearest ``psi_r`` (rad).

        Raises ``RuntimeError`` before any estimate was observed.
        """
        if not self._times:
            raise RuntimeError("LoopPolicy.feedback: no frame with an estimate observed yet")
        x = self._rows[-1].copy()
        if self.options.feedback != "instantaneous":
            x = self._beat_average(float(t), self.options.feedback == "beat_average")
        x[2] = psi_r + float(wrap_angle(x[2] - psi_r))
        return x

    def _beat_average(self, t: float, pose: bool) -> np.ndarray:
        lo = t - self.beat_period + _EPS
        times = np.array([s for s in self._times if lo < s <= t + _EPS])
        rows = np.array([r for s, r in zip(self._times, self._rows, strict=True) if lo < s <= t + _EPS])
        x = self._rows[-1].copy()
        if rows.size == 0:  # no frame in the window (a gap): the latest estimate
            return x
        mean = rows.mean(axis=0)
        x[3:] = mean[3:]
        if pose:
            dt = t - float(np.mean(times))
            vx, vy, wz = mean[3:]
            psi_mid = mean[2] + 0.5 * wz * dt
            c, s = math.cos(psi_mid), math.sin(psi_mid)
            x[0] = mean[0] + dt * (c * vx - s * vy)
            x[1] = mean[1] + dt * (s * vx + c * vy)
            x[2] = mean[2] + wz * dt
        return x

    # --- commands --------------------------------------------------------------------------------------
    def effect(self, t_step: float) -> Effect:
        """When the command computed at ``t_step`` (s) takes effect on the robot."""
        return Effect(arrival=float(t_step) + self.options.latency_s, rule=self.options.command_effect)
