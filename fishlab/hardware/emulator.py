"""A virtual robot behind a real pseudo-terminal: the host cannot tell it from the XBee.

:class:`RobotEmulator` opens a pseudo-terminal pair (``os.openpty``); the host connects to the
slave side's path (``emulator.port``, e.g. ``/dev/pts/5``) with :class:`fishlab.hardware.link.RobotLink`
exactly as to the robot's XBee on ``/dev/ttyUSB0``. The emulator plays the robot's
microcontroller (section IV-A):

* the robot's firmware core decides what the robot obeys (:mod:`fishlab.hardware.firmware`): the
  C core of ``firmware/`` when it is built (``emulator.core == "c"``), else its Python
  specification (``"python"``; ``RobotEmulator(core="python")`` forces it). It decodes the
  protocol-v2 byte stream (any chunking, garbage, corrupted frames), obeys frames in order
  within a session epoch (a late duplicate, a command sent before a stop, an earlier session's
  frame are ignored) and refuses commands beyond the robot's limits (wire counts of its own
  :class:`~fishlab.params.RobotParams`); frames with non-finite values cannot exist on the wire
  and out-of-range ones are dropped, so nothing invalid ever reaches its "servos"
  (:attr:`RobotEmulator.servo_log`);
* a valid fin command takes effect on receipt: the fin beat (eq. 9) restarts at phase 0 with
  the new amplitudes, zeta, bias and period; a stop command puts both fins to neutral (zero
  amplitude, held at the bias);
* the core's watchdog puts the fins to neutral when no valid command has arrived for
  ``watchdog_timeout`` (1.5 s): the host's stop-on-exit is best effort, this is not;
* the core's status frames (4 Hz of clock time, and at once when a new session starts: epoch,
  last sequence number, fin and watchdog state, counters, the limits fingerprint of its robot)
  and its limits frames (1 Hz) go back to the host through the pseudo-terminal;
* ``key=`` (the link key, 32 bytes) runs it in the authenticated mode, as a robot whose firmware
  was built with that key: only frames with a valid MAC are obeyed, its frames carry one;
* the plant (:func:`fishlab.model.simulate_plant`, the blade-element model of eq. 7) is
  integrated beat by beat, lazily, up to the time of each query, on a :class:`Clock`: a
  :class:`RealClock` for live use (optionally faster than real time), a :class:`SimClock` that
  tests and simulated sessions advance explicitly (deterministic, no waiting);
* :attr:`RobotEmulator.camera` is a :class:`~fishlab.hardware.camera.SyntheticCamera` rendering the
  plant's pose, so the marker tracker runs on its frames as on the real overhead camera.

The emulator can be polled by its owner (:meth:`RobotEmulator.poll`, deterministic with a
``SimClock``) or serve the port from a background thread (:meth:`RobotEmulator.start`).
``fishlab emulate`` runs one and prints the port to connect to.
"""

from __future__ import annotations

import errno
import math
import os
import select
import threading
import time
import tty
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from fishlab.hardware.firmware import make_core
from fishlab.hardware.link import Command, accept_on_robot
from fishlab.hardware.vision import Pose
from fishlab.model import BeatPair, Trajectory, simulate_plant
from fishlab.params import FinBeat, RobotParams

__all__ = [
    "WATCHDOG_TIMEOUT",
    "Clock",
    "RealClock",
    "RobotEmulator",
    "ServoEvent",
    "SimClock",
]

#: Seconds without a valid command after which the robot's fins go to neutral.
WATCHDOG_TIMEOUT = 1.5


class Clock(Protocol):
    """Time shared by the emulator and a session: ``now()`` in s, ``sleep(seconds)``."""

    def now(self) -> float:
        """Current time in s (monotonic)."""
        ...

    def sleep(self, seconds: float) -> None:
        """Let ``seconds`` pass."""
        ...


class RealClock:
    """Wall-clock time from ``time.monotonic``, starting at 0, optionally ``speed`` times faster.

    With ``speed > 1`` one simulated second passes in ``1/speed`` wall seconds (everything that
    shares this clock, the session included, runs faster).
    """

    def __init__(self, speed: float = 1.0):
        if not (isinstance(speed, int | float) and math.isfinite(speed) and speed > 0):
            raise ValueError(f"RealClock: speed = {speed!r} must be a finite number > 0")
        self.speed = float(speed)
        self._t0 = time.monotonic()

    def now(self) -> float:
        """Seconds since construction (times ``speed``)."""
        return (time.monotonic() - self._t0) * self.speed

    def sleep(self, seconds: float) -> None:
        """Sleep ``seconds`` of clock time (``seconds / speed`` wall time)."""
        if seconds > 0:
            time.sleep(seconds / self.speed)


class SimClock:
    """A clock that only moves when told to: ``sleep`` and ``advance`` add to ``now()``."""

    def __init__(self, t0: float = 0.0):
        if not math.isfinite(t0):
            raise ValueError("SimClock: t0 must be finite")
        self._t = float(t0)

    def now(self) -> float:
        """The current simulated time in s."""
        return self._t

    def advance(self, seconds: float) -> float:
        """Move time forward by ``seconds`` (>= 0); returns the new time."""
        if not (math.isfinite(seconds) and seconds >= 0):
            raise ValueError(f"SimClock.advance: seconds = {seconds!r} must be finite and >= 0")
        self._t += seconds
        return self._t

    def sleep(self, seconds: float) -> None:
        """Same as :meth:`advance` (no waiting)."""
        self.advance(max(0.0, seconds))


@dataclass(frozen=True)
class ServoEvent:
    """A change of what the emulated servos do.

    Attributes
    ----------
    t : float
        Plant time in s from which the new fin beats apply.
    pair : BeatPair
        The fin beats (eq. 9); neutral means zero amplitudes.
    reason : str
        ``"start"``, ``"command"``, ``"stop"`` or ``"watchdog"``.
    seq : int or None
        Sequence number of the command that caused it.
    noticed_at : float
        Clock time in s at which the emulator processed it (``>= t``; equal with a SimClock).
    """

    t: float
    pair: BeatPair
    reason: str
    seq: int | None
    noticed_at: float

    @property
    def neutral(self) -> bool:
        """True when both fins are still."""
        return self.pair.right.still and self.pair.left.still


class RobotEmulator:
    """The robot's microcontroller and the plant, behind a pseudo-terminal.

    Parameters
    ----------
    robot : RobotParams, optional
        Plant parameters and servo limits (default the paper's, ``data/robot.toml``).
    clock : Clock, optional
        Default a :class:`RealClock`.
    state0 : array_like (6,), optional
        Initial plant state ``(X, Y, psi, v_cx, v_cy, omega_z)`` in m, rad, m/s, rad/s;
        default the middle of the tank, heading +X, at rest.
    watchdog_timeout : float
        Seconds without a valid command before the fins go neutral (default 1.5).
    camera_options : dict, optional
        Keyword arguments of :class:`~fishlab.hardware.camera.SyntheticCamera` (noise, blur, JPEG,
        calibration...) for :attr:`camera`.
    core : {"auto", "c", "python"}
        The firmware core: the C core (``"c"``, an error when it is not built), the Python
        specification (``"python"``), or the C core when built (``"auto"``, default).
        :attr:`core` says which one runs.
    key : bytes, optional
        The link key its firmware was "built" with (:data:`~fishlab.hardware.link.KEY_LEN`
        bytes): the authenticated mode. None: unauthenticated.
    """

    def __init__(self, robot: RobotParams | None = None, clock: Clock | None = None, state0=None,
                 watchdog_timeout: float = WATCHDOG_TIMEOUT, camera_options: dict | None = None,
                 core: str = "auto", key: bytes | None = None):  # fmt: skip
        self.robot = robot if robot is not None else RobotParams.paper()
        self.clock = clock if clock is not None else RealClock()
        if not (math.isfinite(watchdog_timeout) and watchdog_timeout > 0):
            raise ValueError(f"watchdog_timeout = {watchdog_timeout!r} must be finite and > 0 s")
        self.watchdog_timeout = float(watchdog_timeout)
        x0 = np.array([1.15, 0.6, 0.0, 0.0, 0.0, 0.0]) if state0 is None else np.asarray(state0, float)
        if x0.shape != (6,) or not np.all(np.isfinite(x0)):
            raise ValueError(f"state0 must be 6 finite numbers, got {state0!r}")
        #: The firmware core (:class:`~fishlab.hardware.firmware.FirmwareCore` or ``FirmwareModel``).
        self.firmware = make_core(core, self.robot, self.watchdog_timeout, key=key)
        #: True when the firmware runs in the authenticated mode.
        self.authenticated = key is not None
        #: ``"c"`` or ``"python"``: which firmware core runs.
        self.core = self.firmware.core
        #: Status frames written to the host.
        self.status_frames_sent = 0
        self._lock = threading.RLock()
        self._neutral = BeatPair.still(self.robot)
        t0 = self.clock.now()
        self._t0 = t0
        self._core_us = 0  # clock time the firmware core has reached, us since t0
        self.servo_log: list[ServoEvent] = [ServoEvent(t0, self._neutral, "start", None, t0)]
        self._at_rest_stops = 0  # 1 once the first stop found the servos at rest since the start
        self._seg_t0 = t0
        self._seg_pair = self._neutral
        self._traj = Trajectory(np.array([t0]), x0[None, :].copy())
        self._last_valid: float | None = None  # time of the last valid fin command (watchdog armed)
        self._thread: threading.Thread | None = None
        self._stopping = threading.Event()
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)  # bytes pass unchanged: no echo, no line discipline
        os.set_blocking(self._master, False)
        self.port = os.ttyname(self._slave)
        self._closed = False

        from fishlab.hardware.camera import SyntheticCamera

        self.camera = SyntheticCamera(robot=self.robot, pose_source=self.pose, **(camera_options or {}))

    # --- plant --------------------------------------------------------------------------
    def _extend(self, t: float) -> None:
        """Make the current segment's trajectory cover time ``t``."""
        traj = self._traj
        if traj.t[-1] >= t:
            return
        period = self._seg_pair.period
        n = max(1, math.ceil((t - traj.t[-1]) / period - 1e-12))
        ext = simulate_plant(self.robot, [self._seg_pair] * n, traj.final, t0=float(traj.t[-1]))
        # keep the last beat's worth of the old samples (queries never go back further)
        keep = traj.t >= traj.t[-1] - period
        self._traj = Trajectory(np.concatenate([traj.t[keep], ext.t[1:]]),
                                np.concatenate([traj.x[keep], ext.x[1:]]))  # fmt: skip

    def _state_at(self, t: float) -> np.ndarray:
        self._extend(t)
        return self._traj.at(t)

    def _switch(self, t: float, pair: BeatPair, reason: str, seq: int | None) -> None:
        """Start new fin beats at plant time ``t`` (>= the current segment's start)."""
        t = max(t, self._seg_t0)
        x = self._state_at(t)
        self._seg_t0 = t
        self._seg_pair = pair
        self._traj = Trajectory(np.array([t]), x[None, :])
        self.servo_log.append(ServoEvent(t, pair, reason, seq, self.clock.now()))

    @property
    def decoder(self):
        """The firmware's frame decoder counters: ``emulator.decoder.stats`` (a
        :class:`~fishlab.hardware.link.DecoderStats`)."""
        return self.firmware

    @property
    def rejected(self) -> int:
        """Valid frames refused because they exceed this robot's limits."""
        return self.firmware.status()["rejected"]

    def _watchdog(self, now: float) -> None:
        """Bring the firmware core to clock time ``now``: its watchdog, beat, status frames."""
        target = max(self._core_us, round((now - self._t0) * 1e6))
        frame = self.firmware.tick_us(target - self._core_us)  # also at dt = 0: a due status frame
        self._core_us = target
        if frame:
            self._transmit(frame)
        if self._last_valid is not None and self.firmware.status()["watchdog"] == "tripped":
            self._switch(self._last_valid + self.watchdog_timeout, self._neutral, "watchdog", None)
            self._last_valid = None

    def _transmit(self, frame: bytes) -> None:
        """Write a status frame to the host (dropped when nobody reads and the pty is full)."""
        if self._closed:
            return
        try:
            os.write(self._master, frame)
            self.status_frames_sent += 1
        except (BlockingIOError, OSError):
            pass

    def _apply(self, cmd: Command, now: float) -> None:
        """Turn a frame the firmware obeyed into servo beats (the plant's input).

        A host's first frame is a stop (:meth:`fishlab.hardware.link.RobotLink.handshake`):
        while the servos are still at rest since the start it changes nothing they do and is no
        :class:`ServoEvent`."""
        if cmd.stop:
            if len(self.servo_log) == 1 and self._at_rest_stops == 0:  # the first, at rest since the start
                self._at_rest_stops = 1
            else:
                self._switch(now, self._neutral, "stop", cmd.seq)
            self._last_valid = None
            return
        cmd = accept_on_robot(cmd, self.robot)  # the firmware obeyed it: within the limits
        pair = BeatPair(FinBeat(cmd.bias, cmd.amp_right, cmd.period, cmd.zeta),
                        FinBeat(cmd.bias, cmd.amp_left, cmd.period, cmd.zeta))  # fmt: skip
        self._switch(now, pair, "command", cmd.seq)
        self._last_valid = now

    def state(self) -> np.ndarray:
        """The plant state ``(X, Y, psi, v_cx, v_cy, omega_z)`` at ``clock.now()``."""
        with self._lock:
            now = self.clock.now()
            self._watchdog(now)
            return self._state_at(now)

    def pose(self) -> Pose:
        """The plant's pose at ``clock.now()`` (heading wrapped to (-pi, pi])."""
        X, Y, psi = self.state()[:3]
        return Pose(float(X), float(Y), float(math.atan2(math.sin(psi), math.cos(psi))))

    @property
    def fins(self) -> BeatPair:
        """The fin beats the servos run now (after the watchdog check)."""
        with self._lock:
            self._watchdog(self.clock.now())
            return self._seg_pair

    # --- serial side --------------------------------------------------------------------
    def poll(self, timeout: float = 0.0) -> list[Command]:
        """Read what the host has sent, apply it at ``clock.now()``; returns the commands the
        firmware obeyed (including stops).

        Bytes written to the pseudo-terminal reach this side asynchronously (a fraction of a
        millisecond later); ``timeout`` (wall seconds) waits that long for the first bytes when
        none are there yet, e.g. to receive a stop frame just written before closing.
        """
        if timeout > 0 and not self._closed:
            try:
                select.select([self._master], [], [], timeout)
            except (OSError, ValueError):
                pass
        with self._lock:
            if self._closed:
                return []
            chunks = []
            while True:
                try:
                    data = os.read(self._master, 4096)
                except BlockingIOError:
                    break
                except OSError as exc:  # EIO: no slave open (cannot happen while we hold one)
                    if exc.errno == errno.EIO:
                        break
                    raise
                if not data:
                    break
                chunks.append(data)
            now = self.clock.now()
            self._watchdog(now)
            obeyed = self.firmware.feed(b"".join(chunks))
            for cmd in obeyed:
                self._apply(cmd, now)
            if obeyed:
                self._watchdog(now)  # a new session is answered at once (a status frame due now)
            return obeyed

    def start(self) -> RobotEmulator:
        """Serve the port from a daemon thread (for a :class:`RealClock`); returns self."""
        if self._thread is not None:
            return self
        self._stopping.clear()
        self._thread = threading.Thread(target=self._serve, name="fishlab-emulator", daemon=True)
        self._thread.start()
        return self

    def _serve(self) -> None:
        while not self._stopping.is_set():
            with self._lock:
                if self._closed:
                    return
                deadline = None if self._last_valid is None else self._last_valid + self.watchdog_timeout
                wait = 0.05 if deadline is None else min(0.05, max(0.0, deadline - self.clock.now()))
                speed = getattr(self.clock, "speed", 1.0)
                fd = self._master
            try:
                select.select([fd], [], [], wait / speed)
            except (OSError, ValueError):
                return
            self.poll()

    def close(self) -> None:
        """Stop serving and close the pseudo-terminal (a connected host then sees the link
        down). Idempotent."""
        self._stopping.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=1.0)
        self._thread = None
        with self._lock:
            if self._closed:
                return
            self._closed = True
            for fd in (self._master, self._slave):
                try:
                    os.close(fd)
                except OSError:
                    pass

    def __enter__(self) -> RobotEmulator:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self):
        try:
            self.close()
        except Exception:
            pass

    def __repr__(self) -> str:
        state = "closed" if self._closed else "open"
        return f"RobotEmulator(port={self.port!r}, core={self.core!r}, {state})"
