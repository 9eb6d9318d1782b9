"""Live sessions: camera -> tracker -> observer -> controller -> radio link, at ``t_s`` (section IV-A).

The loop's decisions (the feedback the controller sees, the heading branch, when a step is due,
what a late step does) are :class:`fishlab.control.loop.LoopPolicy`'s, built from the same
``[loop]`` of ``data/experiment.toml`` as the simulation's: ``fishlab live`` runs the default loop
(beat-averaged feedback, once per beat). Each command's latency from the frame's read to the
command written is logged (``latency`` of ``log.csv``), with the feedback the controller got
(``X_fb`` ... ``wz_fb``).

:class:`Session` runs the paper's loop from one notebook cell. Every camera frame is tracked
(:class:`fishlab.hardware.vision.MarkerTracker`) and fed to the high-gain observer
(:class:`fishlab.identification.observer.PoseObserver`); every ``t_s`` the controller (backstepping or PID)
computes the next fin beat and the link (:class:`fishlab.hardware.link.RobotLink`) sends it. Without
hardware the session starts the built-in :class:`fishlab.hardware.emulator.RobotEmulator` on a
pseudo-terminal and reads its rendered camera; ``port=...`` or ``FISHLAB_HARDWARE=1`` connects to
the real robot and the overhead camera instead.

Failsafes (settings in ``data/live.toml``):

* markers missing for ``missing_neutral`` (0.5 s): fins to neutral (a stop frame) until the
  markers are seen again; then the observer and the controller restart from the new pose;
* markers missing for ``missing_stop`` (5 s): the session stops;
* a camera outage counts as missing markers: the same frame again (a CRC of the frame, or the
  same ``frame_time`` stamp when the camera has one), ``read()`` returning None, or a ``read()``
  blocking longer than ``frame_timeout`` (:data:`SIM_FRAME_TIMEOUT` of wall time on the simulated
  clock; it runs in a helper thread, so the loop goes on); the tracker forgets its last pose;
* the robot predicted to leave the tank (its estimated position pushed one stopping distance
  along its velocity crosses the walls less a margin): the session stops. While the pose is
  stale the estimate is the observer's prediction and the check keeps a disc around it inside
  the walls, growing with the staleness (:meth:`Session.uncertainty`, from ``max_speed``);
* the link down (a write fails or the port disappears): the session stops with a message;
* before the first fin command the host listens (:meth:`fishlab.hardware.link.RobotLink.handshake`):
  it sends a stop frame and waits for a status frame echoing its session epoch, whose limits
  fingerprint must be its robot file's (else ``"robot limits differ: ..."``, naming the limits,
  and no command is sent); with a link key configured (``$FISHLAB_LINK_KEY_FILE`` or ``[link]
  key_file`` in ``data/live.toml``) every frame carries a MAC and an unauthenticated robot is
  refused;
* no status frame from the robot (protocol v2, 4 Hz) for ``status_timeout`` (1 s): a stop frame
  is sent and the session stops (``"robot silent: ..."``); the status frames are logged
  (``status.csv`` beside ``log.csv``);
* what the status frames say (:class:`fishlab.hardware.link.StatusMonitor`): another epoch than
  the session's (``"foreign epoch: ..."``), a rising ``stale`` (``"stale frames: ..."``) or
  ``rejected`` count (``"robot refusing commands: ..."``), or a frame not taken one ``t_s``
  after it was sent (``"robot not obeying: ..."``) stop the session after a stop frame;
* the cadence (:meth:`fishlab.control.loop.LoopPolicy.step_due`, the simulation's rule): a step
  whose boundary ``k t_s`` has passed is taken at the first frame after it (late when that frame
  is more than a frame period after the boundary); only steps wholly missed (no frame before the
  next boundary) are skipped, never replayed, and a stalled loop does not burst. The session
  stops (``"loop too slow: ..."``) when ``max_consecutive_missed`` (2) steps are missed in a row,
  or more than ``max_missed_fraction`` (10 %) of the steps of the last ``missed_window`` (30 s)
  (``[cadence]`` of ``data/live.toml``); frames a whole period late are skipped too;
* no NaN is ever sent: :class:`fishlab.hardware.link.Command` refuses non-finite values, and a command
  the encoder refuses stops the session.

On every way out (normal end, failsafe, stop button, KeyboardInterrupt, SIGTERM, SIGHUP, any
exception, also while the session is being set up) the link sends a stop command and closes its
port. Every camera frame is logged to
``data/sessions/<timestamp>/`` (:class:`fishlab.sessionlog.SessionLog`: one CSV line per frame,
flushed and fsync-ed, plus a JSON header), so an interrupted session leaves a log readable up
to its last completed step; the log feeds ``notebooks/03_parameter_identification.ipynb``.
"""

from __future__ import annotations

import contextvars
import math
import os
import signal
import threading
import time
import zlib
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from fishlab.config import Bound, ParameterError, check_bounds, schema_keys, sessions_root
from fishlab.params import RobotParams, data_path
from fishlab.scaling import choose_robot

__all__ = ["LiveConfig", "Session", "SessionResult", "hardware_requested", "live_scores", "stopping_distance"]

#: The strict reader's schema of data/live.toml beside the numbers of :data:`_SCHEMA`.
_LINK_KINDS = {"key_file": str}

_SCHEMA = {
    "failsafe": {
        "missing_neutral": "missing_neutral",
        "missing_stop": "missing_stop",
        "link_grace": "link_grace",
        "coast_speed_floor": "coast_speed_floor",
        "min_wall_margin": "min_wall_margin",
        "frame_timeout": "frame_timeout",
        "max_speed": "max_speed",
        "status_timeout": "status_timeout",
    },
    "cadence": {
        "max_consecutive_missed": "max_consecutive_missed",
        "missed_window": "missed_window",
        "max_missed_fraction": "max_missed_fraction",
    },
}
# Plausibility bounds of the safety settings (a value outside would disable a failsafe or freeze
# the loop), units as in data/live.toml; t_s and the frame rate come from their own files.
_BOUNDS = {
    "sample_time": Bound(0.05, 10, "s"), "frame_rate": Bound(1, 1000, "Hz"),
    "missing_neutral": Bound(0.05, 5, "s"), "missing_stop": Bound(0.1, 60, "s"),
    "link_grace": Bound(0.1, 10, "s"), "coast_speed_floor": Bound(1e-5, 0.01, "m/s"),
    "min_wall_margin": Bound(0.001, 0.5, "m"), "frame_timeout": Bound(0.01, 5, "s"),
    "max_speed": Bound(0.01, 1, "m/s"), "status_timeout": Bound(0.5, 5, "s"),
    "max_consecutive_missed": Bound(1, 100, "steps", integer=True), "missed_window": Bound(1, 3600, "s"),
    "max_missed_fraction": Bound(0, 1, "-", lo_open=True),
}  # fmt: skip
_WHERE = {**schema_keys(_SCHEMA), "sample_time": "[timing] control_period (data/experiment.toml)",
          "frame_rate": "[camera] frame_rate (data/observer.toml)"}  # fmt: skip

#: Plausible range of ``status_timeout`` in s: at least two of the robot's status periods
#: (4 Hz), so that one lost status frame does not stop a session; at most 5 s.
STATUS_TIMEOUT_RANGE = (0.5, 5.0)


@dataclass(frozen=True)
class LiveConfig:
    """Session failsafe settings (``data/live.toml``), with ``t_s`` from ``data/experiment.toml``
    and the frame rate from ``data/observer.toml``; all in s, Hz, m/s, m (see the file's
    comments)."""

    sample_time: float
    frame_rate: float
    missing_neutral: float
    missing_stop: float
    link_grace: float
    coast_speed_floor: float
    min_wall_margin: float
    frame_timeout: float = 0.25
    max_speed: float = 0.1
    status_timeout: float = 1.0
    max_consecutive_missed: float = 2
    missed_window: float = 30.0
    max_missed_fraction: float = 0.1
    key_file: str = ""
    source: str = "<LiveConfig>"

    def __post_init__(self):
        for name in _BOUNDS:
            value = getattr(self, name)
            if not (isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)):
                raise ParameterError(f"{self.source}: {_WHERE[name]} = {value!r} must be a finite number")
        check_bounds(self.source, {name: getattr(self, name) for name in _BOUNDS}, _BOUNDS, _WHERE)
        if self.missing_stop <= self.missing_neutral:
            raise ParameterError(
                f"{self.source}: [failsafe] missing_stop = {self.missing_stop!r} must be > missing_neutral "
                f"= {self.missing_neutral!r} s"
            )
        if self.coast_speed_floor >= self.max_speed:
            raise ParameterError(
                f"{self.source}: [failsafe] coast_speed_floor = {self.coast_speed_floor!r} must be < "
                f"max_speed = {self.max_speed!r} m/s"
            )
        if not isinstance(self.key_file, str):
            raise ParameterError(f"{self.source}: [link] key_file = {self.key_file!r} must be a path string")

    @classmethod
    def from_toml(cls, path) -> LiveConfig:
        """Load and validate a file laid out like ``data/live.toml``; ``t_s`` is the experiment's
        (``[timing] control_period`` of ``data/experiment.toml``) and the frame rate the camera's
        (``[camera] frame_rate`` of ``data/observer.toml``), their one sources."""
        from fishlab.config import read_toml_strict
        from fishlab.identification.observer import CameraModel
        from fishlab.settings import experiment_config

        kinds = {sec: dict.fromkeys(keys, float) for sec, keys in _SCHEMA.items()} | {"link": _LINK_KINDS}
        raw = read_toml_strict(Path(path), kinds)
        values = {name: float(raw[sec][key]) for sec, keys in _SCHEMA.items() for key, name in keys.items()}
        key_file = raw["link"]["key_file"]
        if key_file.strip() and key_file.strip().lower() != "none":  # relative to the file's folder
            key_file = str(Path(path).parent / Path(key_file).expanduser())
        return cls(
            **values,
            sample_time=experiment_config().control_period,
            frame_rate=CameraModel.default().frame_rate,
            key_file=key_file,
            source=str(path),
        )

    def link_key(self) -> tuple[bytes | None, Path | None]:
        """The link key of live sessions and its file: ``$FISHLAB_LINK_KEY_FILE``, else ``[link]
        key_file`` (:func:`fishlab.hardware.link.configured_key_file`), read with
        :func:`~fishlab.hardware.link.load_key`; ``(None, None)`` when neither is set."""
        from fishlab.hardware.link import configured_key_file, load_key

        path = configured_key_file(self.key_file)
        return (None, None) if path is None else (load_key(path), path)

    @classmethod
    def default(cls) -> LiveConfig:
        """``data/live.toml``."""
        return cls.from_toml(data_path("live.toml"))


def hardware_requested() -> bool:
    """True when ``FISHLAB_HARDWARE=1``: sessions connect to the real robot by default."""
    return os.environ.get("FISHLAB_HARDWARE", "0") not in ("", "0", "false", "False")


def stopping_distance(speed: float, robot: RobotParams, config: LiveConfig) -> float:
    """Distance in m the robot covers after the decision to stop, from ``speed`` (m/s).

    The beat in progress may run for up to ``t_s`` more, then the body coasts under its drag
    ``m1 dv/dt = -c1 v^2`` (eq. 8), covering ``(m1/c1) ln(v0 / v_floor)`` until its speed falls
    below ``coast_speed_floor``.
    """
    v = abs(float(speed))
    if not math.isfinite(v):
        raise ValueError("stopping_distance: speed must be finite")
    coast = (robot.m1 / robot.c1) * math.log(max(v / config.coast_speed_floor, 1.0)) if robot.c1 > 0 else 0.0
    return v * config.sample_time + coast


@dataclass
class SessionResult:
    """What a session did: why it ended, where its log is, and its samples in memory.

    Attributes
    ----------
    reason : str
        ``"completed"``, ``"stopped by user"``, ``"interrupted"``, ``"markers lost"`` (with the
        camera fault in brackets when the camera was out, e.g. ``"markers lost (camera frozen)"``),
        ``"leaving the tank"``, ``"link down: ..."``, ``"robot silent: ..."``, ``"loop too slow:
        ..."``, what the robot's
        answers showed (``"robot limits differ: ..."``, ``"robot not listening: ..."``, ``"robot
        unauthenticated: ..."``, ``"robot authentication failed: ..."``, ``"robot authenticated,
        this host is not: ..."`` before the first command; ``"foreign epoch: ..."``, ``"stale
        frames: ..."``, ``"robot refusing commands: ..."``, ``"robot not obeying: ..."`` during
        the session) or ``"error: ..."``.
    log_dir : Path or None
    t, true_state, estimate, reference, commands : arrays (see :class:`Session`)
    neutral_events : list of (t_start, t_end) intervals with fins neutral because markers were missing
    sent : int, frames sent to the robot by the loop (commands and stops; the handshake's stop
        frame before the first command is not counted)
    statuses : list of (t, Status) robot status frames received (session time in s)
    camera_faults : list of [t_start, t_end or None, kind] camera outages, kind ``"frozen"`` (the
        same frame again), ``"no frames"`` (``read()`` returned None) or ``"blocked"`` (``read()``
        blocked longer than ``frame_timeout``)
    steps : list of (boundary, t, skipped): every control step taken
        (:meth:`fishlab.control.loop.LoopPolicy.step_due`): its boundary ``k t_s``, the frame time
        it was taken at, and the steps wholly missed before it (s, s, -)
    late_steps : list of (t, delay): steps taken more than one frame period after their boundary
        (s, s); also ``step_late`` in the log's flags
    skipped_steps : list of (t, n): control steps wholly missed (no frame between their boundary
        and the next), not replayed; also ``steps_skipped`` in the log's flags
    step_latencies : list of (t, latency): per command sent, the wall-clock time from the frame's
        read to the command written to the link (s); the log's ``latency`` column
    skipped_frames : int, frames skipped in real time because the loop was a period late or more
    cleanup_errors : list of str, steps of the clean-up that failed (each step runs regardless)
    start : fishlab.hardware.link.SessionStart or None, what the robot answered before the first
        command (its first status echoing the epoch, its limits); None when it did not
    authenticated : bool, the session's frames carried a MAC (a link key was configured)
    """

    reason: str = "not started"
    log_dir: Path | None = None
    t: list = field(default_factory=list)
    measured: list = field(default_factory=list)
    estimate: list = field(default_factory=list)
    reference: list = field(default_factory=list)
    true_state: list = field(default_factory=list)
    commands: list = field(default_factory=list)
    neutral_events: list = field(default_factory=list)
    sent: int = 0
    statuses: list = field(default_factory=list)  # (t, fishlab.hardware.link.Status) received
    camera_faults: list = field(default_factory=list)
    steps: list = field(default_factory=list)
    late_steps: list = field(default_factory=list)
    skipped_steps: list = field(default_factory=list)
    step_latencies: list = field(default_factory=list)
    skipped_frames: int = 0
    cleanup_errors: list = field(default_factory=list)
    start: object = None
    authenticated: bool = False

    def arrays(self) -> dict[str, np.ndarray]:
        """The samples as arrays (``true_state`` only with the emulator)."""
        out = {
            "t": np.asarray(self.t, float),
            "measured": np.asarray(self.measured, float).reshape(-1, 3),
            "estimate": np.asarray(self.estimate, float).reshape(-1, 6),
            "reference": np.asarray(self.reference, float).reshape(-1, 3),
            "commands": np.asarray(self.commands, float).reshape(-1, 4),
        }
        if self.true_state:
            out["true_state"] = np.asarray(self.true_state, float).reshape(-1, 6)
        return out

    def frames_summary(self, frame_rate: float | None = None) -> str:
        """What the session processed, in words: ``"240 frames of 241 at 30 Hz over 8.0 s (1
        dropped), 8 commands sent"``. Frames count as dropped when the loop processed fewer than
        the camera's rate gives over the session's time (``frame_rate`` in Hz, default
        :meth:`LiveConfig.default`'s): the computer did not keep up in real time (``skipped_frames``)
        or the camera delivered none (``camera_faults``)."""
        rate = LiveConfig.default().frame_rate if frame_rate is None else float(frame_rate)
        got, sent = len(self.t), f"{self.sent} commands sent"
        if not got:
            return f"no frames, {sent}"
        span = float(self.t[-1])
        expected = math.floor(span * rate + 1e-6) + 1
        text = f"{got} frames of {expected} at {rate:g} Hz over {span:.1f} s"
        dropped = expected - got
        if dropped > 0:
            why = []
            if self.skipped_frames:
                why.append(f"{self.skipped_frames} skipped because the loop ran late, on a loaded computer")
            if self.camera_faults:
                why.append(f"{len(self.camera_faults)} camera outage(s)")
            text += f" ({dropped} dropped{': ' + '; '.join(why) if why else ''})"
        return f"{text}, {sent}"

    def position_error(self) -> np.ndarray:
        """Distance in m between the estimated position and the reference at every frame."""
        a = self.arrays()
        return np.hypot(
            a["estimate"][:, 0] - a["reference"][:, 0], a["estimate"][:, 1] - a["reference"][:, 1]
        )


def live_scores(result: SessionResult) -> dict[str, float]:
    """Tracking scores of a session on the true trajectory (emulator only): position error mean
    and max (m), heading error mean (deg, wrapped), as in Figs. 5-7."""
    a = result.arrays()
    if "true_state" not in a or len(a["t"]) == 0:
        raise ValueError("live_scores: needs an emulator session with at least one frame")
    true, ref = a["true_state"], a["reference"]
    position = np.hypot(true[:, 0] - ref[:, 0], true[:, 1] - ref[:, 1])
    heading = np.degrees(np.abs(np.angle(np.exp(1j * (true[:, 2] - ref[:, 2])))))
    return {
        "position_mean": float(position.mean()),
        "position_max": float(position.max()),
        "heading_mean": float(heading.mean()),
    }


#: Longest session accepted (s): an hour at 30 frames per second is ~10^5 logged rows.
MAX_DURATION = 3600.0


def _check_duration(duration, where: str) -> float:
    if not (isinstance(duration, int | float) and not isinstance(duration, bool) and math.isfinite(duration)
            and 0 < duration <= MAX_DURATION):  # fmt: skip
        raise ValueError(f"{where}: duration = {duration!r} s must be a number in (0, {MAX_DURATION:g}] s")
    return float(duration)


#: Wall seconds a camera read may take on the simulated clock before it counts as blocked.
SIM_FRAME_TIMEOUT = 2.0

_OUTAGE = {"frozen": "camera frozen", "no frames": "no camera frames", "blocked": "camera read blocked"}


def _fingerprint(frame) -> int | None:
    """A cheap checksum of a frame: CRC-32 of its first row and of every 4th pixel of every 4th
    row (about 0.3 ms for 1280x720). Two frames of a live camera differ by sensor noise
    everywhere; the synthetic camera stamps a counter into row 0. None for a non-image."""
    if not isinstance(frame, np.ndarray) or frame.ndim < 2 or frame.size == 0:
        return None
    crc = zlib.crc32(np.ascontiguousarray(frame[0]))
    return zlib.crc32(np.ascontiguousarray(frame[::4, ::4]), crc)


@dataclass
class _FrameCheck:
    """Tells a repeated frame from a new one: the same content (:func:`_fingerprint`), or the
    same time stamp when the source provides one (a ``frame_time`` attribute, s)."""

    crc: int | None = None
    stamp: float | None = None

    def repeated(self, frame, stamp) -> str | None:
        crc = _fingerprint(frame)
        same = (crc is not None and crc == self.crc) or (stamp is not None and stamp == self.stamp)
        self.crc, self.stamp = crc, stamp
        return "frozen" if same else None


class _FrameReader:
    """Reads the camera in a helper thread, so that a ``read()`` that blocks cannot stall the loop.

    :meth:`read` asks for one frame and waits up to ``timeout`` wall seconds; it returns
    ``(frame, None)``, ``(None, "no frames")`` when the camera returned None, or ``(None,
    "blocked")`` when the read takes longer (the frame it eventually returns is dropped, and
    while it is still stuck every call returns at once). Exceptions of ``read()`` are raised here.
    """

    def __init__(self, camera, timeout: float):
        self.camera = camera
        self.timeout = float(timeout)
        self._cv = threading.Condition()
        self._asked = 0
        self._served = 0
        self._result = (None, None)
        self._closed = False
        self._thread = threading.Thread(target=self._serve, name="fishlab-camera", daemon=True)
        self._thread.start()

    @property
    def busy(self) -> bool:
        """True while a read is in progress (e.g. stuck in the driver)."""
        with self._cv:
            return self._served < self._asked

    def read(self):
        with self._cv:
            if self._served < self._asked:
                return None, "blocked"
            self._asked += 1
            n = self._asked
            self._cv.notify_all()
            if not self._cv.wait_for(lambda: self._served >= n, self.timeout):
                return None, "blocked"
            frame, error = self._result
            self._result = (None, None)
        if error is not None:
            raise error
        return (frame, None) if frame is not None else (None, "no frames")

    def _serve(self) -> None:
        while True:
            with self._cv:
                self._cv.wait_for(lambda: self._closed or self._asked > self._served)
                if self._closed:
                    return
            try:
                result = (self.camera.read(), None)
            except BaseException as exc:  # handed to the loop's thread
                result = (None, exc)
            with self._cv:
                self._result = result
                self._served = self._asked
                self._cv.notify_all()

    def close(self) -> None:
        """End the helper thread (at once when idle; after the stuck read otherwise)."""
        with self._cv:
            self._closed = True
            self._cv.notify_all()
        if not self.busy:
            self._thread.join(timeout=1.0)


#: Signals that stop a session as SIGINT does (those the platform has).
STOP_SIGNALS: tuple = tuple(getattr(signal, n) for n in ("SIGTERM", "SIGHUP") if hasattr(signal, n))
#: Seconds a background session gets to stop after a signal before the signal goes on.
SIGNAL_GRACE = 5.0


class _Signalled(BaseException):
    """A second SIGTERM/SIGHUP while the session is still stopping: end it now."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.name = signal.Signals(signum).name


class _SignalGuard:
    """The signal handlers of a :meth:`Session.run` in the main thread (nothing elsewhere).

    SIGTERM and SIGHUP (unless ignored, e.g. under ``nohup``): the first one asks the loop to
    end at its next frame (reason ``"interrupted by SIGTERM"``), a second one raises at once;
    SIGINT (when Python's default handler is in place) raises KeyboardInterrupt as usual. While
    the session is being closed signals are held back. :meth:`restore` puts the previous
    handlers back and then hands them the signal that came: by default SIGTERM and SIGHUP end
    the process (after the stop frame went out), a held-back SIGINT raises KeyboardInterrupt.
    """

    def __init__(self, session: Session):
        self.session = session
        self.previous: dict = {}
        self.received: int | None = None
        self.held_interrupt = False
        self.cleaning = False

    def install(self) -> None:
        if threading.current_thread() is not threading.main_thread():
            return
        for sig in STOP_SIGNALS:
            prev = signal.getsignal(sig)
            if prev is signal.SIG_IGN or prev is None:  # ignored on purpose, or not Python's to change
                continue
            self.previous[sig] = prev
            signal.signal(sig, self._handle)
        if signal.getsignal(signal.SIGINT) is signal.default_int_handler:
            self.previous[signal.SIGINT] = signal.default_int_handler
            signal.signal(signal.SIGINT, self._handle)

    def _handle(self, signum, frame) -> None:
        if signum == signal.SIGINT:
            if self.cleaning:
                self.held_interrupt = True
                return
            raise KeyboardInterrupt
        first = self.received is None
        self.received = signum
        if first:
            self.session._stop_reason = f"interrupted by {signal.Signals(signum).name}"
            self.session._stop_event.set()
        elif not self.cleaning:
            raise _Signalled(signum)

    def restore(self) -> None:
        for sig, prev in self.previous.items():
            signal.signal(sig, prev)
        self.previous = {}
        if self.received is not None:
            signal.raise_signal(self.received)
        elif self.held_interrupt:
            raise KeyboardInterrupt


class _BackgroundSignalGuard:
    """SIGTERM/SIGHUP handlers installed by :meth:`Session.start` (main thread): stop the
    background session, wait up to :data:`SIGNAL_GRACE` s for it, restore the previous handlers
    and hand them the signal."""

    def __init__(self, session: Session):
        self.session = session
        self.previous: dict = {}

    def install(self) -> None:
        for sig in STOP_SIGNALS:
            prev = signal.getsignal(sig)
            if prev is signal.SIG_IGN or prev is None:
                continue
            self.previous[sig] = prev
            signal.signal(sig, self._handle)

    def _handle(self, signum, frame) -> None:
        session = self.session
        thread = session._thread
        if thread is not None and thread.is_alive():
            session._stop_reason = f"interrupted by {signal.Signals(signum).name}"
            session._stop_event.set()
            thread.join(SIGNAL_GRACE)
        self.restore()
        if session._background_guard is self:
            session._background_guard = None
        signal.raise_signal(signum)

    def restore(self) -> None:
        for sig, prev in self.previous.items():
            if signal.getsignal(sig) == self._handle:  # not replaced by someone else since
                signal.signal(sig, prev)
        self.previous = {}


#: Fastest emulator clock accepted (times the wall clock).
MAX_SPEED_UP = 100.0


def _emulator_options() -> tuple[str, ...]:
    """The keyword arguments of RobotEmulator a session passes through (not those it sets)."""
    import inspect

    from fishlab.hardware.emulator import RobotEmulator

    names = inspect.signature(RobotEmulator).parameters
    return tuple(n for n in names if n not in ("robot", "clock", "state0"))


def _check_log_root(log_root) -> Path:
    """The log folder as a Path; a ValueError when it (or the nearest existing folder above it)
    is not a folder."""
    if log_root is None:
        return sessions_root()
    try:
        root = Path(log_root)
    except TypeError:
        raise ValueError(f"Session: log_root = {log_root!r} must be a folder path") from None
    existing = root
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if existing.exists() and not existing.is_dir():
        what = "is a file" if existing == root else f"lies under the file {existing}"
        raise ValueError(f"Session: log_root = {str(root)!r} {what}, not a folder")
    return root


def _check_arguments(port, camera, robot, clock, realtime, initial_state, config, view, emulator_options,
                     speed) -> None:  # fmt: skip
    """One clear ValueError for a bad :class:`Session` argument (before anything is opened)."""
    if port is not None and not isinstance(port, str | os.PathLike):
        raise ValueError(f"Session: port = {port!r} must be a device path or pyserial URL")
    if camera is not None and not (callable(getattr(camera, "read", None)) or callable(camera)):
        raise ValueError(f"Session: camera = {camera!r} must have read() or be a factory camera(emulator)")
    if robot is not None and not isinstance(robot, RobotParams):
        raise ValueError(f"Session: robot must be a RobotParams, got {type(robot).__name__}")
    if config is not None and not isinstance(config, LiveConfig):
        raise ValueError(f"Session: config must be a LiveConfig, got {type(config).__name__}")
    if clock is not None and not all(callable(getattr(clock, m, None)) for m in ("now", "sleep")):
        raise ValueError(f"Session: clock = {clock!r} must have now() and sleep()")
    if realtime is not None and not isinstance(realtime, bool):
        raise ValueError(f"Session: realtime = {realtime!r} must be True, False or None")
    if view is not None and not callable(view):
        raise ValueError(f"Session: view = {view!r} must be callable: view(reference, tank_size)")
    if not (isinstance(speed, int | float) and not isinstance(speed, bool) and math.isfinite(speed)
            and 0 < speed <= MAX_SPEED_UP):  # fmt: skip
        raise ValueError(f"Session: speed = {speed!r} must be a number in (0, {MAX_SPEED_UP:g}]")
    if emulator_options is not None:
        if not isinstance(emulator_options, dict):
            raise ValueError(f"Session: emulator_options must be a dict, not {emulator_options!r}")
        known = _emulator_options()
        unknown = sorted(set(emulator_options) - set(known))
        if unknown:
            raise ValueError(f"Session: unknown emulator_options {unknown} (known {list(known)})")
        options = emulator_options.get("camera_options")
        if options is not None and not isinstance(options, dict):
            raise ValueError("Session: emulator_options['camera_options'] must be a dict")
    if initial_state is not None:
        try:
            x0 = np.asarray(initial_state, dtype=float)
        except (TypeError, ValueError):
            x0 = None
        if x0 is None or x0.shape != (6,) or not np.all(np.isfinite(x0)):
            raise ValueError(
                f"Session: initial_state = {initial_state!r} must be 6 finite numbers (X, Y, psi, vx, vy, wz)"
            )


def _session_key(key, config: LiveConfig) -> tuple[bytes | None, Path | None]:
    """``Session(key=...)``: ``(key bytes or None, the file or None)``; ValueError /
    ParameterError naming the argument or the file."""
    from fishlab.hardware.link import KEY_LEN, load_key

    if isinstance(key, str) and key == "config":
        return config.link_key()
    if key is None:
        return None, None
    if isinstance(key, bytes | bytearray):
        if len(key) != KEY_LEN:
            raise ValueError(f"Session: key must be {KEY_LEN} bytes, got {len(key)}")
        return bytes(key), None
    if isinstance(key, str | os.PathLike):
        return load_key(key), Path(key)
    raise ValueError(f"Session: key = {key!r} must be 'config', None, {KEY_LEN} bytes or a key file path")


@dataclass
class _Resources:
    """What a session has opened so far (closed by :meth:`Session._close`)."""

    clock: object = None
    link: object = None
    camera: object = None
    own_camera: bool = False
    reader: _FrameReader | None = None
    log: object = None
    looping: bool = False


class Session:
    """One live tracking session (see the module docstring).

    Parameters
    ----------
    controller : {"backstepping", "pid"} or Controller
    reference : fishlab.reference.Reference, optional
        Default :func:`fishlab.reference.paper_reference`. Session time 0 is reference time 0.
    port : str, optional
        Serial port / pyserial URL of the robot's XBee. None: the real robot only when
        ``FISHLAB_HARDWARE=1`` (then ``FISHLAB_PORT``, default ``/dev/ttyUSB0``), else the
        built-in emulator.
    camera : Camera or callable, optional
        Anything with ``read() -> frame | None`` (e.g. ``fishlab.hardware.camera.VideoCamera(0)``), or, with
        the emulator, a factory ``camera(emulator) -> Camera`` (e.g. to hide the markers for a
        while). Default: the emulator's rendered camera, or camera 0 with hardware.
    robot : RobotParams, optional
        Default the chosen robot (:func:`fishlab.scaling.choose_robot`: ``FISHLAB_ROBOT``, else
        Table I).
    scaling : Scaling or None or "default"
        For the backstepping controller; "default" is the chosen robot's identified scaling
        (``FISHLAB_SCALING``, else ``data/scaling.toml``; refused when it was identified for
        another robot file, :meth:`fishlab.scaling.RobotChoice.scaling`).
    clock : Clock, optional
        Default: with the emulator a :class:`~fishlab.hardware.emulator.SimClock` when ``realtime`` is False
        (the session advances it frame by frame: deterministic, as fast as the computer allows),
        else a ``RealClock``.
    realtime : bool
        Pace the loop with the wall clock (True with hardware).
    initial_state : array_like (6,), optional
        The emulated robot's start (default: the reference start, at rest).
    log_root : path, optional
        Folder of the session logs (default ``data/sessions``); a session writes
        ``<log_root>/<UTC timestamp>/``.
    config : LiveConfig, optional
    view : callable, optional
        ``view(reference, tank_size)`` returns an object whose ``update(result)`` is called every
        control step, e.g. :class:`fishlab.viz.live_view.LiveView` (a figure redrawn in the
        notebook) or the CLI's status line. None: no view.
    emulator_options : dict, optional
        Extra keyword arguments for :class:`~fishlab.hardware.emulator.RobotEmulator`
        (e.g. ``camera_options``).
    speed : float
        With the emulator in real time: run the shared clock this many times faster than the wall.
    loop : LoopOptions, optional
        The loop (default ``[loop]`` of ``data/experiment.toml``, as in simulation): its feedback
        view, heading branch and step timing are :class:`fishlab.control.loop.LoopPolicy`'s, the
        same object :func:`fishlab.experiment.run_trial` uses. Its ``latency_s``, ``walls`` and
        ``servo_model`` describe the simulated plant and are not used here (the real latency is
        measured and logged); ``command_effect`` must be ``"on_arrival"`` (the firmware's rule).
    key : "config", None, bytes or path
        The link key (authenticated frames, ``firmware/PROTOCOL.md``): ``"config"`` (default)
        the one configured, ``$FISHLAB_LINK_KEY_FILE`` or ``[link] key_file`` of
        ``data/live.toml`` (none when neither is set); None: no key; the 32 key bytes; or a key
        file (:func:`fishlab.hardware.link.load_key`). With a key the session refuses a robot
        whose frames carry no valid MAC. The built-in emulator gets the same key (unless
        ``emulator_options`` says ``key``), as a robot built with it.
    """

    def __init__(
        self,
        controller="backstepping",
        reference=None,
        port: str | None = None,
        camera=None,
        robot: RobotParams | None = None,
        scaling="default",
        clock=None,
        realtime: bool | None = None,
        initial_state=None,
        log_root=None,
        config: LiveConfig | None = None,
        view=None,
        emulator_options: dict | None = None,
        speed: float = 1.0,
        loop=None,
        key="config",
    ):
        from fishlab.control.loop import LoopPolicy
        from fishlab.reference import paper_reference
        from fishlab.settings import ExperimentConfig, LoopOptions

        _check_arguments(port, camera, robot, clock, realtime, initial_state, config, view,
                         emulator_options, speed)  # fmt: skip
        self.robot = robot if robot is not None else choose_robot().robot
        self.config = config if config is not None else LiveConfig.default()
        #: The link key (None: unauthenticated frames) and the file it came from.
        self.key, self.key_file = _session_key(key, self.config)
        self.reference = reference if reference is not None else paper_reference()
        self.view = view
        self.log_root = _check_log_root(log_root)
        if port is None and hardware_requested():
            port = os.environ.get("FISHLAB_PORT", "/dev/ttyUSB0")
        self.hardware = port is not None
        self.realtime = self.hardware if realtime is None else bool(realtime)
        if self.hardware and speed != 1.0:
            raise ValueError("Session: speed != 1 needs the emulator (the real robot runs in real time)")
        if self.hardware and camera is not None and not callable(getattr(camera, "read", None)):
            raise ValueError("Session: with the robot, camera needs read() (a factory needs the emulator)")
        self.speed = float(speed)
        self.loop = ExperimentConfig.default().loop if loop is None else loop
        if not isinstance(self.loop, LoopOptions):
            raise ValueError(
                f"Session: loop must be a fishlab.settings.LoopOptions, got {type(self.loop).__name__}")
        if self.loop.command_effect != "on_arrival":
            raise ValueError(f"Session: loop.command_effect = {self.loop.command_effect!r}: the robot's "
                             "firmware restarts the fin beat when a command arrives ('on_arrival'); "
                             "'next_beat' is a simulation sensitivity")  # fmt: skip
        #: The loop's decisions, shared with the simulation (:class:`fishlab.control.loop.LoopPolicy`).
        self.policy = LoopPolicy(self.loop, self.config.sample_time, self.robot.period,
                                 self.config.frame_rate)  # fmt: skip
        self.controller = self._make_controller(controller, scaling)
        self.emulator = None
        self._emulator_options = dict(emulator_options or {})
        self._initial_state = None if initial_state is None else np.asarray(initial_state, float).copy()
        self._port = port
        self._camera = camera
        self._clock = clock
        self._stop_event = threading.Event()
        self._stop_reason: str | None = None
        self._monitor = None  # fishlab.hardware.link.StatusMonitor of the running session
        self._thread: threading.Thread | None = None
        self._background_guard: _BackgroundSignalGuard | None = None
        self.result = SessionResult()

    # --- construction helpers ------------------------------------------------------------
    def _make_controller(self, controller, scaling):
        from fishlab.control import PID, Backstepping

        if controller == "backstepping":
            if isinstance(scaling, str) and scaling == "default":
                scaling = choose_robot().scaling()
            return Backstepping(self.robot, scaling=scaling, sample_time=self.config.sample_time)
        if controller == "pid":
            return PID(self.robot, sample_time=self.config.sample_time)
        if hasattr(controller, "step") and hasattr(controller, "reset"):
            return controller
        raise ValueError(f"controller must be 'backstepping', 'pid' or a Controller, got {controller!r}")

    def _open(self, res: _Resources):
        """Start the emulator (without hardware), open the link and the camera.

        Each one is put into ``res`` as soon as it exists, so that :meth:`run` closes whatever
        was opened when a later step fails or is interrupted.
        """
        from fishlab.hardware.emulator import RealClock, RobotEmulator, SimClock
        from fishlab.hardware.link import RobotLink

        clock = self._clock
        self._monitor = None
        if self.hardware:
            res.clock = clock if clock is not None else RealClock()
            res.link = RobotLink(self._port, robot=self.robot, key=self.key)  # first: refuses a port in use
            self._listen(res.link)
            camera = self._camera
            if camera is None:
                from fishlab.hardware.camera import VideoCamera

                camera = VideoCamera(0)
                res.own_camera = True
            res.camera = camera
            return
        if clock is None:
            clock = RealClock(self.speed) if self.realtime else SimClock()
        res.clock = clock
        state0 = self._initial_state
        if state0 is None:
            ref0 = self.reference.sample(0.0)
            state0 = [ref0.X_r, ref0.Y_r, ref0.psi_r, 0.0, 0.0, 0.0]
        options = {"key": self.key, **self._emulator_options}  # the emulated robot has the session's key
        self.emulator = RobotEmulator(robot=self.robot, clock=clock, state0=state0, **options)
        if self.realtime:
            self.emulator.start()
        res.link = RobotLink(self.emulator.port, robot=self.robot, key=self.key)
        self._listen(res.link)
        camera = self._camera
        if camera is None:
            camera = self.emulator.camera
        elif not hasattr(camera, "read"):  # a factory: camera(emulator) -> Camera (tests, occlusions)
            camera = camera(self.emulator)
            if not callable(getattr(camera, "read", None)):
                raise ValueError(f"Session: the camera factory returned {camera!r}, which has no read()")
        res.camera = camera

    def _listen(self, link) -> None:
        """The start of the session on the link (:meth:`RobotLink.handshake`): a stop frame, the
        robot's answer echoing the epoch with this robot file's limits, in the link's
        authentication mode; then the :class:`~fishlab.hardware.link.StatusMonitor` that reads
        every later status frame. Raises :class:`~fishlab.hardware.link.RobotCheckError` (the
        session's stop reason) when the robot is not one to command."""
        from fishlab.hardware.link import StatusMonitor

        result = self.result
        result.authenticated = link.authenticated
        wait = None
        if self.emulator is not None and not self.realtime:
            wait = lambda seconds: self.emulator.poll(timeout=seconds)  # noqa: E731 (the robot runs)
        try:
            start = link.handshake(timeout=self.config.status_timeout, wait=wait)
        finally:
            self._deliver()
        # the status frames read by the handshake, logged at the loop's first check (session time 0)
        self._early_statuses = list(start.received)
        result.start = start
        self._monitor = StatusMonitor(start, obey_within=self.config.sample_time)
        self._seen_seq = link.next_seq
        self._check_t = 0.0

    def _header(self, tracker) -> dict:
        from dataclasses import asdict

        cal = tracker.calibration
        header = {
            "created": datetime.now(UTC).isoformat(timespec="seconds"),
            "mode": "hardware" if self.hardware else "emulator",
            "port": self._port,
            "controller": type(self.controller).__name__,
            "robot": {k: v for k, v in asdict(self.robot).items()},
            "live": {k: v for k, v in asdict(self.config).items()},
            "loop": {k: v for k, v in asdict(self.loop).items() if k != "source"},
            "calibration": {
                "homography": np.asarray(cal.homography).tolist(),
                "tank_size": list(cal.tank_size),
            },
            "reference": repr(self.reference)[:500],
            "started_unix": time.time(),
            "speed": self.speed,
            "link": self._link_header(),
        }
        gains = getattr(self.controller, "gains", None)
        if gains is not None:
            header["gains"] = {k: v for k, v in asdict(gains).items() if isinstance(v, int | float | str)}
        return header

    def _link_header(self) -> dict:
        """The link's start for the log header: epoch, authentication, the robot's answer."""
        start = self.result.start
        out = {"authenticated": self.key is not None,
               "key_file": None if self.key_file is None else str(self.key_file)}  # fmt: skip
        if start is not None:
            out |= {"epoch": start.epoch, "robot_fingerprint": start.status.fingerprint,
                    "robot_uptime_s": start.status.uptime,
                    "robot_auth_failures": start.status.auth_failures}  # fmt: skip
            if start.limits is not None:
                out["robot_limits"] = {n: getattr(start.limits.limits, n) for n in start.limits.limits.FIELDS}
        return out

    # --- failsafe geometry -----------------------------------------------------------------
    def uncertainty(self, speed: float, staleness: float, moving: float | None = None) -> float:
        """Radius in m around a stale estimate's *predicted* position within which the robot is.

        ``staleness`` (s) is the time since the last fresh pose, ``moving`` (s, default
        ``staleness``) how much of it the fins may have been beating (the stop frame went out
        after ``moving``). With the robot's speed bounded by ``max_speed`` (``data/live.toml``),
        it is within ``max_speed * moving`` of the last estimate while beating, plus one
        stopping distance from ``max_speed`` (:func:`stopping_distance`) once the fins are
        neutral; the prediction itself moved ``speed * staleness`` (``speed``: the estimate's,
        m/s), hence ``r = max_speed * moving + [stopped] stopping_distance(max_speed) + speed *
        staleness``. Zero for a fresh pose.
        """
        s = max(0.0, float(staleness))
        if s == 0.0:
            return 0.0
        moving = s if moving is None else min(max(0.0, float(moving)), s)
        vmax = self.config.max_speed
        coast = stopping_distance(vmax, self.robot, self.config) if moving < s else 0.0
        return vmax * moving + coast + abs(float(speed)) * s

    def leaving_tank(self, state, tank_size, staleness: float = 0.0, moving: float | None = None) -> bool:
        """True when the estimated position pushed one stopping distance along the velocity
        leaves the tank less ``min_wall_margin``.

        For a stale estimate (``staleness`` s since the last fresh pose; the observer's state is
        then its prediction, the last estimate advanced at its velocity) the disc of radius
        :meth:`uncertainty` around that point must stay inside too.
        """
        X, Y, psi, vx, vy = (float(v) for v in state[:5])
        speed = math.hypot(vx, vy)
        d = stopping_distance(speed, self.robot, self.config)
        c, s = math.cos(psi), math.sin(psi)
        if speed > 0:
            X += d * (vx * c - vy * s) / speed
            Y += d * (vx * s + vy * c) / speed
        m = self.config.min_wall_margin + self.uncertainty(speed, staleness, moving)
        L, W = tank_size
        return not (m <= X <= L - m and m <= Y <= W - m)

    # --- the loop --------------------------------------------------------------------------
    def run(self, duration: float, log: bool = True) -> SessionResult:
        """Run for ``duration`` s of session time (blocking); returns the :class:`SessionResult`.

        Set-up (emulator, port, camera, tracker, log) is inside the clean-up: whatever fails or
        is interrupted, from the first step on, the link sends a stop frame (once open), the
        port, the log and the emulator are closed, and ``result.reason`` says why it ended.
        KeyboardInterrupt ends the session cleanly (reason ``"interrupted"``); any other
        exception is re-raised after the fins were stopped and the port closed, as is a
        :class:`~fishlab.hardware.link.LinkError` while the session is being set up (e.g. the
        port is in use); a link failure during the loop ends it with ``"link down: ..."``.

        In the main thread SIGTERM and SIGHUP stop the session as SIGINT does (at the next frame;
        a second signal at once; reason ``"interrupted by SIGTERM"``). Their handlers are
        installed for the session's duration only; afterwards the previous handlers get the
        signal, so by default the process then ends as it would have, but with the fins
        stopped, the port closed and the log complete. A signal ignored before (``nohup``) stays
        ignored. In a background thread see :meth:`start`.
        """
        duration = _check_duration(duration, "Session.run")
        return self._run(duration, log, fresh=True)

    def _run(self, duration: float, log: bool, fresh: bool) -> SessionResult:
        from fishlab.hardware.link import LinkError, RobotCheckError

        if fresh:  # (start() resets these before its thread runs, so an early stop() is kept)
            self._stop_event.clear()
            self._stop_reason = None
        result = self.result = SessionResult(reason="running")
        self.emulator = None
        res = _Resources()
        guard = _SignalGuard(self)
        try:
            guard.install()
            try:
                self._setup_and_loop(duration, log, res, result)
            except KeyboardInterrupt:
                result.reason = "interrupted"
            except _Signalled as exc:
                result.reason = f"interrupted by {exc.name}"
            except RobotCheckError as exc:  # the robot's answer at the start: no command was sent
                result.reason = str(exc)
            except LinkError as exc:
                result.reason = f"link down: {exc}"
                if not res.looping:
                    raise
            except BaseException as exc:
                result.reason = f"error: {type(exc).__name__}: {exc}"
                raise
            finally:
                guard.cleaning = True  # signals now wait until the fins are stopped
                self._close(res, result)
        finally:
            guard.restore()  # the previous handlers, then what they do with a signal that came
        return result

    def _setup_and_loop(self, duration, log, res: _Resources, result: SessionResult) -> None:
        from fishlab.hardware.vision import MarkerTracker
        from fishlab.identification.observer import PoseObserver
        from fishlab.sessionlog import FLAGS, SessionLog

        self._open(res)
        camera = res.camera
        tracker = MarkerTracker(getattr(camera, "calibration", None) or _default_calibration())
        observer = PoseObserver()
        self.controller.reset()
        plot = self.view(self.reference, tracker.calibration.tank_size) if self.view is not None else None
        if log:
            stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%S%fZ")
            res.log = SessionLog.create(self.log_root / stamp, self._header(tracker))
            result.log_dir = res.log.folder
        # On the simulated clock the wall time a read takes says nothing about the camera (the
        # machine may just be busy): wait longer before calling it blocked, so a run does not
        # depend on the load.
        timeout = self.config.frame_timeout
        if not self.realtime:
            timeout = max(timeout, SIM_FRAME_TIMEOUT)
        res.reader = _FrameReader(camera, timeout)
        res.looping = True
        self._loop(duration, res.clock, res.reader, res.link, tracker, observer, res.log, result, plot, FLAGS)

    def _close(self, res: _Resources, result: SessionResult) -> None:
        """Stop the fins and close everything :meth:`_open` and the set-up opened, each step on
        its own (a failing step does not skip the others; its error goes to
        ``result.cleanup_errors``)."""
        steps = []
        if res.link is not None:
            steps.append(("link", res.link.close))  # sends the stop command (best effort), closes the port
        if self.emulator is not None:
            steps.append(("deliver", self._deliver))  # let the emulated robot receive the stop frame
        if res.log is not None:
            steps.append(("log", lambda: res.log.close(reason=result.reason)))  # the reason into the header
        if self.emulator is not None:
            steps.append(("emulator", self.emulator.close))
        if res.reader is not None:
            steps.append(("frame reader", res.reader.close))
        if res.own_camera and res.camera is not None and hasattr(res.camera, "close"):
            if res.reader is None or not res.reader.busy:  # never release a device a read is stuck in
                steps.append(("camera", res.camera.close))
        for name, step in steps:
            try:
                step()
            except Exception as exc:  # every step must run; the error is reported
                result.cleanup_errors.append(f"{name}: {type(exc).__name__}: {exc}")

    def _loop(self, duration, clock, reader, link, tracker, observer, session_log, result, plot, FLAGS):
        cfg = self.config
        tank = tracker.calibration.tank_size
        frame_dt = 1.0 / cfg.frame_rate
        policy = self.policy
        policy.reset()
        t0 = clock.now()
        last_seen = None  # session time of the last fresh frame with both markers
        neutral_since = None
        reacquire = False
        command = (0.0, 0.0, 1.0, 0.0)  # gamma_AR, gamma_AL, zeta, solve_time in force
        self._beat_start = math.nan  # session time the fin beats in force started (NaN: fins still)
        self._last_status_t = 0.0  # session time of the last status frame (the start before one)
        frame_index = 0
        previous = _FrameCheck()
        outage = None  # the camera fault in progress: None, "frozen", "no frames" or "blocked"
        while True:
            t = frame_index * frame_dt if not self.realtime else clock.now() - t0
            if t > duration + 1e-9:
                result.reason = self._end_of_session(duration, result)
                return
            if self._stop_event.is_set():
                result.reason = self._stop_reason or "stopped by user"
                return
            if self._robot_silent(link, t, session_log, result):
                return
            frame, fault = reader.read()
            read_wall = time.perf_counter()  # the frame is in: the step's latency counts from here
            if fault is None:
                fault = previous.repeated(frame, getattr(reader.camera, "frame_time", None))
            flags = 0
            if fault is not None:  # a camera outage is a frame without markers
                flags |= FLAGS["camera_fault"]
                if outage is None:
                    tracker.reset()  # the robot may be anywhere when the camera is back
                    result.camera_faults.append([t, None, fault])
                pose = None
            else:
                if outage is not None:
                    result.camera_faults[-1][1] = t
                pose = tracker.locate(frame)
            outage = fault
            if pose is None:
                flags |= FLAGS["pose_missing"]
                est = observer.update(t, None) if last_seen is not None else None
                missing_for = t - (last_seen if last_seen is not None else 0.0)
                if missing_for >= cfg.missing_stop:
                    result.reason = "markers lost" + (f" ({_OUTAGE[outage]})" if outage else "")
                    self._log(session_log, result, t, None, est, None, command, flags, FLAGS)
                    return
                if missing_for >= cfg.missing_neutral and neutral_since is None:
                    link.stop()
                    result.sent += 1
                    self._deliver()
                    neutral_since = t
                    command = (0.0, 0.0, 1.0, 0.0)
                    self._beat_start = math.nan
                    reacquire = True
            else:
                measured = (pose.x, pose.y, pose.psi)
                if last_seen is None or reacquire:
                    est = observer.reset(t, measured)
                    policy.forget()  # the observer restarted: no average over the old estimates
                    if reacquire:
                        self.controller.reset()
                        result.neutral_events.append((neutral_since, t))
                    reacquire = False
                    neutral_since = None
                else:
                    est = observer.update(t, measured)
                last_seen = t
            if est is not None:
                policy.observe(t, est.state(), est.valid)
            ref = self.reference.sample(t)
            if est is not None:
                stale = t - last_seen
                moving = None if neutral_since is None else neutral_since - last_seen
                if self.leaving_tank(est.state(), tank, staleness=stale, moving=moving):
                    result.reason = "leaving the tank"
                    self._log(session_log, result, t, pose, est, ref, command, flags, FLAGS)
                    return
            step = policy.step_due(t)
            feedback = latency = None
            if step is not None:
                flags |= self._count_step(step, result, FLAGS)
                too_slow = self._too_slow(result)
                if too_slow is not None:
                    result.reason = too_slow
                    self._log(session_log, result, t, pose, est, ref, command, flags, FLAGS)
                    return
                if neutral_since is None and policy.ready:
                    feedback = policy.feedback(t, ref.psi_r)
                    cmd = self.controller.step(t, feedback, ref)
                    link.send_fins(cmd.gamma_AR, cmd.gamma_AL, cmd.zeta)  # refuses NaN/out of range
                    latency = time.perf_counter() - read_wall
                    result.step_latencies.append((t, latency))
                    result.sent += 1
                    self._deliver()
                    command = (cmd.gamma_AR, cmd.gamma_AL, cmd.zeta, cmd.solve_time)
                    self._beat_start = t  # the robot restarts its beat on receipt (fishlab.hardware.emulator)
                    flags |= FLAGS["new_command"]
                    if plot is not None:
                        plot.update(result)
            self._log(session_log, result, t, pose, est, ref, command, flags, FLAGS, feedback, latency)
            frame_index += 1
            if self.realtime:
                behind = math.floor((clock.now() - t0) / frame_dt + 1e-9) - frame_index
                if behind > 0:  # frames a whole period late are skipped, not read back to back
                    result.skipped_frames += behind
                    frame_index += behind
                wait = t0 + frame_index * frame_dt - clock.now()
                if wait > 0:
                    clock.sleep(wait)
            else:
                clock.sleep(t0 + frame_index * frame_dt - clock.now())

    def _end_of_session(self, duration: float, result: SessionResult) -> str:
        """``"completed"``, or why not: steps whose boundaries fell before the end and were never
        taken (a stall at the end) are missed steps too (a boundary at the end itself is not),
        and ``max_consecutive_missed`` of them stop the session as during it."""
        t_s = self.config.sample_time
        last_k = math.ceil(duration / t_s - 1e-9) - 1  # boundaries before the end
        taken = round(result.steps[-1][0] / t_s) if result.steps else -1
        missed = last_k - taken
        if missed <= 0:
            return "completed"
        result.skipped_steps.append((duration, missed))
        if missed >= self.config.max_consecutive_missed:
            return (f"loop too slow: {missed} consecutive control steps missed before the end at "
                    f"{duration:.2f} s (limit {self.config.max_consecutive_missed:g}, [cadence] of "
                    "data/live.toml)")
        return "completed"

    def _count_step(self, step, result: SessionResult, FLAGS) -> int:
        """Record a due step's lateness and the steps wholly missed before it; the log's flags."""
        flags = 0
        result.steps.append((step.boundary, step.t, step.skipped))
        if step.late:
            flags |= FLAGS["step_late"]
            result.late_steps.append((step.t, step.delay))
        if step.skipped > 0:
            flags |= FLAGS["steps_skipped"]
            result.skipped_steps.append((step.t, step.skipped))
        return flags

    def _too_slow(self, result: SessionResult) -> str | None:
        """Why the session must stop because it keeps missing steps (``[cadence]`` of
        ``data/live.toml``), or None: ``max_consecutive_missed`` steps missed in a row, or more
        than ``max_missed_fraction`` of the steps whose boundaries fell in the last
        ``missed_window`` seconds."""
        cfg = self.config
        boundary, t, skipped = result.steps[-1]
        if skipped >= cfg.max_consecutive_missed:
            return (f"loop too slow: {skipped} consecutive control steps missed before t = {t:.2f} s "
                    f"(limit {cfg.max_consecutive_missed:g}, [cadence] of data/live.toml)")
        if boundary < cfg.missed_window - 1e-9:
            return None
        lo = boundary - cfg.missed_window
        due = missed = 0
        for b, _, n in reversed(result.steps):
            if b <= lo + 1e-9:
                break
            due += 1 + n
            missed += n
        if due and missed / due > cfg.max_missed_fraction:
            return (f"loop too slow: {missed} of {due} control steps missed in the {cfg.missed_window:g} s "
                    f"before t = {t:.2f} s (limit {100 * cfg.max_missed_fraction:g} %, [cadence] of "
                    "data/live.toml)")
        return None

    def _robot_silent(self, link, t, session_log, result) -> bool:
        """Take the robot's status frames (logged) and read what they say; True, after a stop
        frame, when the session must stop (``result.reason`` says why): no status frame has
        arrived for ``status_timeout`` s (the robot or its radio is gone), or the
        :class:`~fishlab.hardware.link.StatusMonitor` found a foreign epoch, a rising ``stale``
        or ``rejected`` count, or a frame not taken one ``t_s`` after it was sent.

        The frames the link sent since the previous call (its sequence numbers) are dated at
        that call's session time: the loop checks at the top of an iteration and sends later in
        it, at the same ``t``."""
        monitor = self._monitor
        if monitor is not None:
            while self._seen_seq != link.next_seq:
                monitor.sent(self._seen_seq, self._check_t)
                self._seen_seq = (self._seen_seq + 1) & 0xFFFF
            self._check_t = t
        early, self._early_statuses = getattr(self, "_early_statuses", []), []
        for status in early:  # read by the handshake, before the first check
            result.statuses.append((0.0, status))
            if session_log is not None:
                session_log.append_status({"t": 0.0, **status.as_row()})
        sent = 0  # status frames the simulated robot has written so far
        if self.emulator is not None and not self.realtime:
            self.emulator.poll()  # the simulated robot runs (and reports) at session time
            sent = self.emulator.status_frames_sent
        for attempt in range(2):
            statuses = link.poll_status()
            deadline = time.monotonic() + 0.05
            while len(result.statuses) + len(statuses) < sent and time.monotonic() < deadline:
                time.sleep(0.0005)  # the pty delivers asynchronously: wait for what was written
                statuses += link.poll_status()
            for status in statuses:
                self._last_status_t = t
                result.statuses.append((t, status))
                if session_log is not None:
                    session_log.append_status({"t": t, **status.as_row()})
                reason = monitor.check(status, t) if monitor is not None else None
                if reason is not None:
                    return self._stop_for(link, result, reason)
            reason = monitor.overdue(t) if monitor is not None else None
            if reason is not None:
                return self._stop_for(link, result, reason)
            silent = t - getattr(self, "_last_status_t", 0.0)
            if silent < self.config.status_timeout:
                return False
            if attempt == 0 and self.realtime:
                time.sleep(0.1)  # this loop may have stalled (a slow step): let pending bytes in
        return self._stop_for(link, result, f"robot silent: no status frame for {silent:.2f} s")

    def _stop_for(self, link, result, reason: str) -> bool:
        """Send a stop frame (the fins to neutral), set ``result.reason``; returns True."""
        link.stop()
        result.sent += 1
        self._deliver()
        result.reason = reason
        return True

    def _deliver(self) -> None:
        """On the simulated clock, have the emulator read what was just written, at the same
        session time (the bytes cross the pseudo-terminal asynchronously; waiting for them keeps
        runs deterministic). In real time the emulator's own thread reads them."""
        if self.emulator is not None and not self.realtime:
            self.emulator.poll(timeout=0.05)

    def _log(self, session_log, result, t, pose, est, ref, command, flags, FLAGS, feedback=None,
             latency=None):  # fmt: skip
        measured = (pose.x, pose.y, pose.psi) if pose is not None else (math.nan,) * 3
        state = est.state() if est is not None else np.full(6, math.nan)
        if est is not None and not est.valid:
            flags |= FLAGS["estimate_invalid"]
        refpose = (ref.X_r, ref.Y_r, ref.psi_r) if ref is not None else (math.nan,) * 3
        result.t.append(t)
        result.measured.append(measured)
        result.estimate.append(state)
        result.reference.append(refpose)
        result.commands.append(command)
        if self.emulator is not None:
            result.true_state.append(self.emulator.state())
        if session_log is not None:
            row = {"t": t, "X_meas": measured[0], "Y_meas": measured[1], "psi_meas": measured[2],
                   "X_est": state[0], "Y_est": state[1], "psi_est": state[2], "vx_est": state[3],
                   "vy_est": state[4], "wz_est": state[5], "X_ref": refpose[0], "Y_ref": refpose[1],
                   "psi_ref": refpose[2], "gamma_AR": command[0], "gamma_AL": command[1],
                   "zeta": command[2], "solve_time": command[3], "flags": flags,
                   "beat_time": (t - self._beat_start) % self.robot.period,
                   "latency": math.nan if latency is None else latency}  # fmt: skip
            if feedback is not None:
                row |= dict(zip(("X_fb", "Y_fb", "psi_fb", "vx_fb", "vy_fb", "wz_fb"), feedback, strict=True))
            session_log.append(row)

    # --- background use with a stop button -------------------------------------------------
    def start(self, duration: float) -> Session:
        """Run in a background thread (the notebook stays responsive; see :meth:`stop_button`).

        Called from the main thread, it installs SIGTERM and SIGHUP handlers that stop the
        session (stop frame, port, log and emulator closed, within ``SIGNAL_GRACE`` s) and then
        give the signal to the previous handler (by default: the process ends). :meth:`wait`
        restores the previous handlers once the session has ended. From another thread no
        handler can be installed (Python allows it only in the main thread): a signal then
        ends the process as usual, the links still open are closed with a stop frame at
        interpreter exit (``atexit``, not on SIGKILL or a default SIGTERM), and the robot's
        watchdog stops the fins 1.5 s after the last command whatever happens.
        """
        duration = _check_duration(duration, "Session.start")
        if self._thread is not None and self._thread.is_alive():
            raise RuntimeError("Session.start: already running")
        self._stop_event.clear()
        self._stop_reason = None
        # the thread runs in a copy of the caller's context: in a notebook, the view's output
        # (e.g. LiveView's figure) then lands in the cell that started the session, not in
        # whichever cell happens to be executing when it draws
        context = contextvars.copy_context()
        self._thread = threading.Thread(
            target=context.run, args=(self._run, duration, True, False), name="fishlab-session", daemon=True
        )
        if threading.current_thread() is threading.main_thread():
            if self._background_guard is not None:
                self._background_guard.restore()
            self._background_guard = _BackgroundSignalGuard(self)
            self._background_guard.install()
        self._thread.start()
        return self

    def stop(self) -> None:
        """Ask a running session to end at its next frame (fins stopped, port closed)."""
        self._stop_event.set()

    def wait(self, timeout: float | None = None) -> SessionResult:
        """Wait for a background session to end; returns its result (restores the signal
        handlers :meth:`start` installed once it has ended, when called from the main thread)."""
        if self._thread is not None:
            self._thread.join(timeout)
            if (not self._thread.is_alive() and self._background_guard is not None
                    and threading.current_thread() is threading.main_thread()):  # fmt: skip
                self._background_guard.restore()
                self._background_guard = None
        return self.result

    def stop_button(self):
        """An ipywidgets button that calls :meth:`stop`."""
        import ipywidgets

        button = ipywidgets.Button(description="Stop session", button_style="danger", icon="stop")
        button.on_click(lambda _: self.stop())
        return button


def _default_calibration():
    from fishlab.hardware.vision import CameraCalibration

    return CameraCalibration.default()
