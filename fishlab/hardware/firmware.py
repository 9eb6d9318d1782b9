"""The robot's firmware core on the host: the C core (ctypes) and its Python specification.

The robot's side of the link (section IV-A: a dsPIC30F6014 drives two HS-5086WP servos and
listens to the XBee) is portable C in ``firmware/core/`` (``firmware/README.md``). The same
sources build, on the host, into a shared library (``pip install -e .`` builds it as the plain
C extension ``fishlab/hardware/_native/fishcore*.so``; :func:`build_library` compiles it anywhere with
a C compiler). Two interchangeable robot cores:

* :class:`FirmwareCore` — the C core through ``ctypes``;
* :class:`FirmwareModel` — the executable specification in Python (the C core must behave the
  same; the differential tests compare them on random byte streams).

Both offer ``feed(data) -> list[Command]`` (the frames the robot obeys, in order: a command
within its limits and newer than everything before it in its epoch, or a stop),
``tick(dt_s) -> bytes`` (time passes: watchdog, eq. (9) beat, servo rate limit; returns the
status frame to transmit when one is due), ``servo_angles() -> (right, left)`` in rad and
``status() -> dict``. :class:`fishlab.hardware.emulator.RobotEmulator` runs one of them.

What the robot does (both cores):

* frames: protocol v2 (:mod:`fishlab.hardware.link`); values outside the protocol bounds are
  dropped, commands beyond the robot's limits (:class:`~fishlab.hardware.link.RobotLimits`,
  wire counts from ``data/robot.toml``) are refused and counted;
* ordering: sequence numbers must advance within a session epoch; a new epoch is a new host
  session (accepted, nothing counted lost, a status frame and the limits frame sent at once);
  frames of the last 4 retired epochs are ignored (authenticated mode: a new epoch must be ahead
  of the current one);
* authenticated mode (``key=``, the link key provisioned at build time): only host frames with
  a valid MAC are taken (the others counted), status and limits frames carry a MAC;
* a command takes effect on receipt, its beat (eq. 9) starting at phase 0; a stop puts both
  fins to neutral (the bias);
* watchdog: no command obeyed for ``watchdog_us`` (1.5 s) puts the fins to neutral;
* servos: the eq. (9) angle is followed at most at :data:`SERVO_RATE_MAX` (HS-5086WP datasheet,
  0.17 s/60 deg at 4.8 V: the slower end of its supply range, see ``firmware/core/fishcore.h``)
  and mapped to a pulse width of :data:`SERVO_CENTER_US` +- :data:`SERVO_US_PER_RAD` per rad
  around the neutral angle (the left servo mirrored), clamped to 750..2250 us;
* status frames every 0.25 s of ticks (4 Hz), a limits frame after every fourth (1 Hz).

``python -m fishlab.hardware.firmware --write-vectors`` writes ``firmware/test_vectors/`` and
``firmware/port/robot_limits.h`` (checked against a fresh generation by the tests and read by
the C tests); ``--new-key PATH`` writes a fresh link key outside the repository and
``--key-header KEYFILE HEADER`` the C header that provisions it into a firmware build.
"""

from __future__ import annotations

import argparse
import ctypes
import glob
import hashlib
import importlib.machinery
import math
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from fishlab.fins import fin_angle
from fishlab.hardware.link import (
    KEY_LEN,
    LIMITS_EVERY,
    TYPE_AUTH,
    TYPE_COMMAND,
    TYPE_STATUS,
    TYPE_STOP,
    VERSION,
    Command,
    DecoderStats,
    FrameDecoder,
    RobotLimits,
    Status,
    _check_key,
    cobs_encode,
    command_from_counts,
    crc16_ccitt_false,
    encode_command,
    encode_limits,
    encode_status,
    frame_mac,
    load_key,
    new_key_file,
    stop_command,
)
from fishlab.params import FinBeat, RobotParams

__all__ = [
    "FIRMWARE_DIR",
    "PWM_PERIOD",
    "SERVO_CENTER_US",
    "SERVO_PULSE_RANGE_US",
    "SERVO_RATE_MAX",
    "SERVO_SECONDS_PER_60DEG",
    "SERVO_US_PER_RAD",
    "CFrameDecoder",
    "FirmwareCore",
    "FirmwareModel",
    "FirmwareUnavailableError",
    "build_library",
    "core_available",
    "generate_vectors",
    "library_path",
    "load_library",
    "make_core",
    "write_vectors",
]

#: The repository's ``firmware/`` folder (C sources, tests, vectors).
FIRMWARE_DIR = Path(__file__).resolve().parents[2] / "firmware"

#: HS-5086WP speed at 4.8 V (datasheet; 0.14 s/60 deg at 6 V), s per 60 deg.
SERVO_SECONDS_PER_60DEG = 0.17
#: The servo rate limit, rad/s: (pi/3) / 0.17 s = 6.16 rad/s.
SERVO_RATE_MAX = (math.pi / 3) / SERVO_SECONDS_PER_60DEG
#: Pulse width at the neutral fin angle, us (Hitec convention).
SERVO_CENTER_US = 1500.0
#: Pulse-width slope, us/rad (Hitec: 400 us per 45 deg).
SERVO_US_PER_RAD = 400.0 / (math.pi / 4)
#: Pulse widths the firmware emits, us.
SERVO_PULSE_RANGE_US = (750.0, 2250.0)
#: Servo frame (50 Hz) and the firmware's tick on the robot, s.
PWM_PERIOD = 0.02

_FIN_NEUTRAL, _FIN_BEATING, _FIN_STOPPED, _FIN_WATCHDOG = range(4)
_WD_DISARMED, _WD_ARMED, _WD_TRIPPED = range(3)
_FIN_NAMES = ("neutral", "beating", "stopped", "watchdog")
_WD_NAMES = ("disarmed", "armed", "tripped")
_RETIRED_EPOCHS = 4
_U32 = 0xFFFFFFFF


class FirmwareUnavailableError(RuntimeError):
    """The C core's shared library is not built or cannot be loaded (message says why)."""


def _limits_for(
    robot: RobotParams | None, limits: RobotLimits | None, watchdog_timeout: float
) -> RobotLimits:
    if limits is not None:
        return limits
    return RobotLimits.from_robot(robot if robot is not None else RobotParams.paper(), watchdog_timeout)


def _check_limits(lim: RobotLimits) -> None:
    """The checks of ``fc_limits_check`` (ValueError naming the field)."""
    problems = [
        (not 0 < lim.amp_max <= 15707, "amp_max"),
        (not 500 <= lim.zeta_min <= lim.zeta_max <= 65000, "zeta_min/zeta_max"),
        (not 1 <= lim.bias_min <= lim.bias_max <= 31415, "bias_min/bias_max"),
        (not 50 <= lim.period_min <= lim.period_max <= 60000, "period_min/period_max"),
        (not 0 <= lim.servo_min < lim.servo_max <= 31416, "servo_min/servo_max"),
        (not lim.servo_min <= lim.neutral <= lim.servo_max, "neutral"),
        (
            not (0 < lim.watchdog_us <= _U32 and 0 < lim.status_period_us <= _U32),
            "watchdog_us/status_period_us",
        ),
    ]
    for bad, name in problems:
        if bad:
            raise ValueError(f"firmware limits: {name} out of range in {lim}")


def _dt_us(dt_s: float) -> int:
    if not (isinstance(dt_s, int | float) and math.isfinite(dt_s) and dt_s >= 0):
        raise ValueError(f"tick: dt_s = {dt_s!r} must be finite and >= 0 s")
    return round(dt_s * 1e6)


# --- the Python specification --------------------------------------------------------------
class FirmwareModel:
    """The robot's firmware in Python: the executable specification of ``firmware/core``.

    Parameters
    ----------
    robot : RobotParams, optional
        The robot whose limits are enforced (default ``data/robot.toml``).
    limits : RobotLimits, optional
        Instead of ``robot``: the limits in wire counts.
    watchdog_timeout : float
        s without an obeyed command before the fins go neutral (1.5 s).
    key : bytes, optional
        The link key (:data:`~fishlab.hardware.link.KEY_LEN` bytes): the authenticated mode.
    """

    core = "python"

    def __init__(
        self,
        robot: RobotParams | None = None,
        limits: RobotLimits | None = None,
        watchdog_timeout: float = 1.5,
        key: bytes | None = None,
    ):
        self.limits = _limits_for(robot, limits, watchdog_timeout)
        _check_limits(self.limits)
        self.key = _check_key(key)
        self.decoder = FrameDecoder(statuses=False, key=self.key)
        self._limits_due = False
        self._neutral = self.limits.neutral * 1e-4
        self._have_session = False
        self._epoch = 0
        self._retired: list[int] = []
        self._last_seq = 0
        self._status_seq = 0
        self._counters = dict.fromkeys(
            ("accepted", "rejected", "stale", "lost", "sessions", "watchdog_trips"), 0
        )
        self._beats: tuple[FinBeat, FinBeat] | None = None
        self._fin_state = _FIN_NEUTRAL
        self._watchdog = _WD_DISARMED
        self._period_us = 1_000_000
        self._beat_us = 0
        self._since_valid_us = 0
        self._uptime_us = 0
        self._status_timer_us = self.limits.status_period_us
        self._supply_mv = 0xFFFF
        self._target = [self._neutral, self._neutral]
        self._angle = [self._neutral, self._neutral]
        self._limited = [False, False]

    def __repr__(self) -> str:
        return f"FirmwareModel(epoch={self._epoch:#010x}, fins={_FIN_NAMES[self._fin_state]})"

    @property
    def stats(self) -> DecoderStats:
        """The frame decoder's counters."""
        return self.decoder.stats

    # --- frames ----------------------------------------------------------------------------
    def feed(self, data: bytes) -> list[Command]:
        """Bytes received from the host; returns the frames obeyed, in order (module docstring)."""
        obeyed = []
        for cmd in self.decoder.feed(data):
            if not self._in_order(cmd):
                continue
            if not cmd.stop and self.limits.refusal(cmd) is not None:
                self._counters["rejected"] += 1
                continue
            self._counters["accepted"] += 1
            self._apply(cmd)
            obeyed.append(cmd)
        return obeyed

    def _adopt(self, cmd: Command) -> None:
        """A new host session: numbering afresh; a status frame (with the limits frame) due now."""
        self._have_session, self._epoch, self._last_seq = True, cmd.epoch, cmd.seq
        self._counters["sessions"] += 1
        self._status_timer_us = self.limits.status_period_us
        self._limits_due = True

    def _in_order(self, cmd: Command) -> bool:
        c = self._counters
        if not self._have_session:
            self._adopt(cmd)
            return True
        if cmd.epoch == self._epoch:
            d = (cmd.seq - self._last_seq) & 0xFFFF
            if d == 0 or d >= 0x8000:
                c["stale"] += 1
                return False
            c["lost"] += d - 1
            self._last_seq = cmd.seq
            return True
        if self.key is not None:
            if (cmd.epoch - self._epoch) & _U32 >= 0x80000000:  # authenticated: only ahead
                c["stale"] += 1
                return False
        elif cmd.epoch in self._retired:
            c["stale"] += 1
            return False
        self._retired = [self._epoch, *self._retired][:_RETIRED_EPOCHS]
        self._adopt(cmd)
        return True

    def _go_neutral(self, state: int) -> None:
        self._beats = None
        self._period_us = 1_000_000
        self._beat_us = 0
        self._fin_state = state
        self._target = [self._neutral, self._neutral]

    def _apply(self, cmd: Command) -> None:
        self._since_valid_us = 0
        if cmd.stop:
            self._go_neutral(_FIN_STOPPED)
            self._watchdog = _WD_DISARMED
            return
        a_r, a_l, z, b, p = cmd.counts()
        # eq. (9) with the values as received (counts times units), as the C core
        self._beats = (
            FinBeat(b * 1e-4, a_r * 1e-4, p * 1e-3, z * 1e-4),
            FinBeat(b * 1e-4, a_l * 1e-4, p * 1e-3, z * 1e-4),
        )
        self._period_us = p * 1000
        self._beat_us = 0
        self._fin_state = _FIN_BEATING
        self._watchdog = _WD_ARMED
        self._target = [float(fin_angle(0.0, beat)) for beat in self._beats]

    # --- time ------------------------------------------------------------------------------
    def tick(self, dt_s: float) -> bytes:
        """Let ``dt_s`` seconds pass (rounded to us); returns a status frame when one is due."""
        return self.tick_us(_dt_us(dt_s))

    def tick_us(self, dt_us: int) -> bytes:
        """Let ``dt_us`` microseconds pass; returns a status frame when one is due, else b""."""
        out = b""
        while dt_us > _U32:  # the C core takes uint32 steps
            out = self._tick(_U32) or out
            dt_us -= _U32
        return self._tick(int(dt_us)) or out

    def _tick(self, dt_us: int) -> bytes:
        self._uptime_us += dt_us
        self._status_timer_us = min(self._status_timer_us + dt_us, _U32)
        self._since_valid_us = min(self._since_valid_us + dt_us, _U32)
        if self._watchdog == _WD_ARMED and self._since_valid_us >= self.limits.watchdog_us:
            self._go_neutral(_FIN_WATCHDOG)
            self._watchdog = _WD_TRIPPED
            self._counters["watchdog_trips"] += 1
        if self._fin_state == _FIN_BEATING:
            self._beat_us = (self._beat_us + dt_us % self._period_us) % self._period_us
            self._target = [float(fin_angle(self._beat_us * 1e-6, beat)) for beat in self._beats]
        step = SERVO_RATE_MAX * dt_us * 1e-6
        for s in (0, 1):
            e = self._target[s] - self._angle[s]
            self._limited[s] = abs(e) > step
            self._angle[s] = self._angle[s] + math.copysign(step, e) if self._limited[s] else self._target[s]
        return self.status_frame() if self._status_timer_us >= self.limits.status_period_us else b""

    # --- outputs ---------------------------------------------------------------------------
    def servo_angles(self) -> tuple[float, float]:
        """Rate-limited servo angles ``(right, left)`` in rad (eq. 9 followed at most at
        :data:`SERVO_RATE_MAX`)."""
        return (self._angle[0], self._angle[1])

    def target_angles(self) -> tuple[float, float]:
        """The eq. (9) fin angles ``(right, left)`` in rad at the current beat time."""
        return (self._target[0], self._target[1])

    def pulse_widths(self) -> tuple[float, float]:
        """Servo pulse widths ``(right, left)`` in s (1/16 us resolution, as the C core)."""
        return tuple(_pulse_q4(a - self._neutral, side) / 16e6 for side, a in enumerate(self._angle))

    def set_supply(self, volts: float | None) -> None:
        """Record the supply voltage in V (None: not measured)."""
        self._supply_mv = 0xFFFF if volts is None else min(0xFFFE, max(0, round(volts * 1000)))

    def status(self) -> dict:
        """The robot's state and counters (see :func:`_status_dict`)."""
        st = self.decoder.stats
        return _status_dict(
            epoch=self._epoch,
            last_seq=self._last_seq,
            status_seq=self._status_seq,
            have_session=self._have_session,
            fin_state=self._fin_state,
            watchdog=self._watchdog,
            limited=tuple(self._limited),
            beat_us=self._beat_us,
            since_valid_us=self._since_valid_us,
            uptime_ms=(self._uptime_us // 1000) & _U32,
            supply_mv=self._supply_mv,
            decoder=tuple(getattr(st, k) for k in _DECODER_FIELDS),
            counters=self._counters,
            authenticated=self.key is not None,
            fingerprint=self.limits.fingerprint,
        )

    def status_frame(self) -> bytes:
        """Build the status frame now, followed by the limits frame when one is due (every
        fourth, and after a new session), and restart the status timer, as the robot sends it."""
        s = self.status()
        remaining = 0
        if self._watchdog == _WD_ARMED and self._since_valid_us < self.limits.watchdog_us:
            remaining = min(0xFFFF, -(-(self.limits.watchdog_us - self._since_valid_us) // 1000))
        frame = encode_status(_status_record(s, remaining), self.key)
        if self._limits_due or self._status_seq % LIMITS_EVERY == 0:
            frame += encode_limits(self.limits, self._epoch, self._status_seq, self.key)
            self._limits_due = False
        self._status_seq = (self._status_seq + 1) & 0xFFFF
        period = self.limits.status_period_us
        if self._status_timer_us >= period:
            self._status_timer_us -= period
        if self._status_timer_us >= period:
            self._status_timer_us = 0
        return frame


def _status_record(s: dict, remaining_ms: int) -> Status:
    flags = int(s["session"]) | (2 if s["rate_limited"][0] else 0) | (4 if s["rate_limited"][1] else 0)
    supply = s["supply_voltage"]
    return Status(
        epoch=s["epoch"],
        seq=s["status_seq"],
        last_seq=s["last_seq"],
        fin_state=_FIN_NAMES.index(s["fin_state"]),
        watchdog=_WD_NAMES.index(s["watchdog"]),
        flags=flags,
        watchdog_left=remaining_ms / 1000,
        supply_voltage=supply,
        uptime=s["uptime"],
        accepted=s["accepted"] & 0xFFFF,
        bad_frames=(s["crc_errors"] + s["malformed"]) & 0xFFFF,
        rejected=(s["rejected"] + s["invalid"]) & 0xFFFF,
        stale=s["stale"] & 0xFFFF,
        lost=s["lost"] & 0xFFFF,
        auth_failures=(s["bad_mac"] + s["missing_mac"] + s["unkeyed_mac"]) & 0xFFFF,
        fingerprint=s["fingerprint"],
    )


def _status_dict(
    *,
    epoch,
    last_seq,
    status_seq,
    have_session,
    fin_state,
    watchdog,
    limited,
    beat_us,
    since_valid_us,
    uptime_ms,
    supply_mv,
    decoder,
    counters,
    authenticated,
    fingerprint,
) -> dict:
    """The ``status()`` dict of both cores.

    Keys: ``epoch``, ``last_seq``, ``status_seq``, ``session`` (bool), ``fin_state``
    (``"neutral"``, ``"beating"``, ``"stopped"``, ``"watchdog"``), ``watchdog`` (``"disarmed"``,
    ``"armed"``, ``"tripped"``), ``rate_limited`` ``(right, left)``, ``beat_time`` and
    ``since_valid`` in s, ``uptime`` in s (ms resolution), ``supply_voltage`` in V or None,
    ``authenticated`` (bool: a link key is set), ``fingerprint`` (the limits fingerprint), and
    the counters ``bytes_in``, ``frames``, ``crc_errors``, ``malformed``, ``invalid``,
    ``discarded_bytes``, ``bad_mac``, ``missing_mac``, ``unkeyed_mac``, ``auth_failures`` (their
    sum), ``accepted``, ``rejected``, ``stale``, ``lost``, ``sessions``, ``watchdog_trips``.
    """
    keys = _DECODER_FIELDS
    out = {
        "epoch": int(epoch),
        "last_seq": int(last_seq),
        "status_seq": int(status_seq),
        "session": bool(have_session),
        "fin_state": _FIN_NAMES[fin_state],
        "watchdog": _WD_NAMES[watchdog],
        "rate_limited": (bool(limited[0]), bool(limited[1])),
        "beat_time": beat_us * 1e-6,
        "since_valid": since_valid_us * 1e-6,
        "uptime": uptime_ms / 1000,
        "supply_voltage": None if supply_mv == 0xFFFF else supply_mv / 1000,
        "authenticated": bool(authenticated),
        "fingerprint": int(fingerprint) & _U32,
    }
    out.update({k: int(v) & _U32 for k, v in zip(keys, decoder, strict=True)})
    out["auth_failures"] = (out["bad_mac"] + out["missing_mac"] + out["unkeyed_mac"]) & _U32
    out.update({k: int(v) & _U32 for k, v in counters.items()})
    return out


def _pulse_q4(offset: float, side: int) -> int:
    """Pulse width in 1/16 us for an angle ``offset`` rad from neutral (side 0 right, 1 left)."""
    us = SERVO_CENTER_US + (1.0 if side == 0 else -1.0) * offset * SERVO_US_PER_RAD
    us = min(max(us, SERVO_PULSE_RANGE_US[0]), SERVO_PULSE_RANGE_US[1])
    return int(us * 16.0 + 0.5)


# --- the C core through ctypes -------------------------------------------------------------
class _CCommand(ctypes.Structure):
    _fields_ = [
        ("epoch", ctypes.c_uint32),
        ("seq", ctypes.c_uint16),
        ("type", ctypes.c_uint8),
        ("authenticated", ctypes.c_uint8),
        ("amp_right", ctypes.c_uint16),
        ("amp_left", ctypes.c_uint16),
        ("zeta", ctypes.c_uint16),
        ("bias", ctypes.c_uint16),
        ("period", ctypes.c_uint16),
    ]


class _CLimits(ctypes.Structure):
    _fields_ = [(name, ctypes.c_uint16) for name in RobotLimits.FIELDS[:10]] + [
        ("watchdog_us", ctypes.c_uint32),
        ("status_period_us", ctypes.c_uint32),
    ]


_STATUS_FIELDS = (
    "epoch",
    "last_seq",
    "status_seq",
    "have_session",
    "fin_state",
    "watchdog",
    "limited_right",
    "limited_left",
    "beat_us",
    "since_valid_us",
    "uptime_ms",
    "supply_mv",
    "bytes_in",
    "frames",
    "crc_errors",
    "malformed",
    "invalid",
    "discarded_bytes",
    "bad_mac",
    "missing_mac",
    "unkeyed_mac",
    "accepted",
    "rejected",
    "stale",
    "lost",
    "sessions",
    "watchdog_trips",
    "authenticated",
    "fingerprint",
)


class _CStatus(ctypes.Structure):
    _fields_ = [(name, ctypes.c_uint32) for name in _STATUS_FIELDS]


_DECODER_FIELDS = ("bytes_in", "frames", "crc_errors", "malformed", "invalid", "discarded_bytes", "bad_mac",
                   "missing_mac", "unkeyed_mac")  # fmt: skip


class _CDecoderStats(ctypes.Structure):
    _fields_ = [(name, ctypes.c_uint32) for name in _DECODER_FIELDS]


def library_path() -> Path | None:
    """The C core's shared library: ``$FISHLAB_FIRMWARE_LIB`` if set, else the extension built
    by ``pip install -e .`` / ``setup.py build_ext --inplace`` next to this module; None if
    there is none."""
    env = os.environ.get("FISHLAB_FIRMWARE_LIB")
    if env:
        return Path(env)
    here = Path(__file__).resolve().parent / "_native"
    for suffix in importlib.machinery.EXTENSION_SUFFIXES:
        hits = sorted(glob.glob(str(here / f"fishcore{suffix}")))
        if hits:
            return Path(hits[0])
    return None


_LIBRARIES: dict[str, ctypes.CDLL] = {}


def load_library(path: str | os.PathLike | None = None) -> ctypes.CDLL:
    """Load (once per path) and check the C core's shared library.

    Raises :class:`FirmwareUnavailableError` when it is not built, cannot be loaded, or its
    structures do not match the ctypes mirrors here.
    """
    p = Path(path) if path is not None else library_path()
    if p is None:
        raise FirmwareUnavailableError(
            "the C firmware core is not built (pip install -e . builds it; "
            "fishlab.hardware.firmware.build_library compiles it)"
        )
    key = str(p)
    if key in _LIBRARIES:
        return _LIBRARIES[key]
    try:
        lib = ctypes.CDLL(key)
    except OSError as exc:
        raise FirmwareUnavailableError(f"cannot load the C firmware core {p}: {exc}") from None
    vp, u8p, sz = ctypes.c_void_p, ctypes.POINTER(ctypes.c_uint8), ctypes.c_size_t
    for name, res, args in [
        ("fc_core_size", sz, []),
        ("fc_decoder_size", sz, []),
        ("fc_command_size", sz, []),
        ("fc_limits_size", sz, []),
        ("fc_status_size", sz, []),
        ("fc_decoder_stats_size", sz, []),
        ("fc_decoder_get_stats", None, [vp, ctypes.POINTER(_CDecoderStats)]),
        ("fc_core_init", ctypes.c_int, [vp, ctypes.POINTER(_CLimits)]),
        ("fc_core_feed", sz, [vp, u8p, sz, ctypes.POINTER(_CCommand), sz]),
        ("fc_decoder_init", None, [vp]),
        ("fc_decoder_feed", sz, [vp, u8p, sz, ctypes.POINTER(_CCommand), sz]),
        ("fc_core_tick", None, [vp, ctypes.c_uint32]),
        ("fc_core_status_due", ctypes.c_int, [vp]),
        ("fc_core_status_frame", sz, [vp, u8p, sz]),
        ("fc_core_get_status", None, [vp, ctypes.POINTER(_CStatus)]),
        ("fc_core_angle", ctypes.c_float, [vp, ctypes.c_int]),
        ("fc_core_target", ctypes.c_float, [vp, ctypes.c_int]),
        ("fc_core_pulse_q4", ctypes.c_uint16, [vp, ctypes.c_int]),
        ("fc_core_set_supply", None, [vp, ctypes.c_uint16]),
        ("fc_crc16", ctypes.c_uint16, [ctypes.c_uint16, u8p, sz]),
        ("fc_core_set_key", ctypes.c_int, [vp, u8p, sz]),
        ("fc_decoder_set_key", ctypes.c_int, [vp, u8p, sz]),
        ("fc_blake2s", None, [u8p, sz, u8p, sz, u8p, sz]),
        ("fc_limits_fingerprint", ctypes.c_uint32, [ctypes.POINTER(_CLimits)]),
    ]:
        try:
            fn = getattr(lib, name)
        except AttributeError:
            raise FirmwareUnavailableError(f"{p} is not the fishlab firmware core (no {name})") from None
        fn.restype, fn.argtypes = res, args
    structs = (
        ("command", _CCommand),
        ("limits", _CLimits),
        ("status", _CStatus),
        ("decoder_stats", _CDecoderStats),
    )
    for name, struct in structs:
        if getattr(lib, f"fc_{name}_size")() != ctypes.sizeof(struct):
            raise FirmwareUnavailableError(f"{p}: fc_{name} layout differs from its ctypes mirror")
    _LIBRARIES[key] = lib
    return lib


def core_available() -> bool:
    """True when the C core's shared library is built and loads."""
    try:
        load_library()
    except FirmwareUnavailableError:
        return False
    return True


def _bytes_arg(data: bytes):
    buf = (ctypes.c_uint8 * max(1, len(data))).from_buffer_copy(data or b"\0")
    return buf


def _command_of(c: _CCommand) -> Command:
    if c.type == TYPE_STOP:
        return stop_command(c.seq, c.epoch)
    return command_from_counts(
        c.seq, TYPE_COMMAND, (c.amp_right, c.amp_left, c.zeta, c.bias, c.period), c.epoch
    )


class FirmwareCore:
    """The C firmware core (``firmware/core/fishcore.c``) through ctypes; the same interface
    as :class:`FirmwareModel`.

    Parameters
    ----------
    robot, limits, watchdog_timeout, key
        As :class:`FirmwareModel` (the limits go to ``fc_core_init`` in a ``fc_limits``, the key
        to ``fc_core_set_key``).
    library : path, optional
        The shared library (default :func:`library_path`).

    Raises
    ------
    FirmwareUnavailableError
        When the library is not built.
    """

    core = "c"

    def __init__(
        self,
        robot: RobotParams | None = None,
        limits: RobotLimits | None = None,
        watchdog_timeout: float = 1.5,
        library=None,
        key: bytes | None = None,
    ):
        self._lib = load_library(library)
        self.limits = _limits_for(robot, limits, watchdog_timeout)
        _check_limits(self.limits)
        self.key = _check_key(key)
        self._core = ctypes.create_string_buffer(self._lib.fc_core_size())
        lim = _CLimits(**{name: getattr(self.limits, name) for name in RobotLimits.FIELDS})
        rc = self._lib.fc_core_init(self._core, ctypes.byref(lim))
        if rc != 0:
            raise ValueError(f"fc_core_init refused the limits (code {rc}): {self.limits}")
        if self.key is not None and self._lib.fc_core_set_key(self._core, _bytes_arg(self.key), KEY_LEN) != 0:
            raise ValueError("fc_core_set_key refused the key")

    def __repr__(self) -> str:
        s = self.status()
        return f"FirmwareCore(epoch={s['epoch']:#010x}, fins={s['fin_state']})"

    @property
    def stats(self) -> DecoderStats:
        """The frame decoder's counters (those the C decoder keeps; the others stay 0)."""
        s = self.status()
        return DecoderStats(**{k: s[k] for k in _DECODER_FIELDS})

    def feed(self, data: bytes) -> list[Command]:
        """Bytes received from the host; returns the frames obeyed, in order."""
        if not isinstance(data, bytes | bytearray | memoryview):
            raise TypeError(f"feed needs bytes, got {type(data).__name__}")
        data = bytes(data)
        if not data:
            return []
        room = len(data) // 12 + 1  # an obeyed frame takes >= 13 bytes
        out = (_CCommand * room)()
        n = self._lib.fc_core_feed(self._core, _bytes_arg(data), len(data), out, room)
        return [_command_of(out[k]) for k in range(min(n, room))]

    def tick(self, dt_s: float) -> bytes:
        """Let ``dt_s`` seconds pass (rounded to us); returns a status frame when one is due."""
        return self.tick_us(_dt_us(dt_s))

    def tick_us(self, dt_us: int) -> bytes:
        """Let ``dt_us`` microseconds pass; returns a status frame when one is due, else b""."""
        while dt_us > _U32:
            self._lib.fc_core_tick(self._core, _U32)
            dt_us -= _U32
        self._lib.fc_core_tick(self._core, int(dt_us))
        return self.status_frame() if self._lib.fc_core_status_due(self._core) else b""

    def status_frame(self) -> bytes:
        """Build the status frame now, with the limits frame when due (and restart the status
        timer)."""
        out = (ctypes.c_uint8 * 128)()
        n = self._lib.fc_core_status_frame(self._core, out, 128)
        return bytes(out[:n])

    def servo_angles(self) -> tuple[float, float]:
        """Rate-limited servo angles ``(right, left)`` in rad."""
        return (float(self._lib.fc_core_angle(self._core, 0)), float(self._lib.fc_core_angle(self._core, 1)))

    def target_angles(self) -> tuple[float, float]:
        """The eq. (9) fin angles ``(right, left)`` in rad at the current beat time."""
        return (
            float(self._lib.fc_core_target(self._core, 0)),
            float(self._lib.fc_core_target(self._core, 1)),
        )

    def pulse_widths(self) -> tuple[float, float]:
        """Servo pulse widths ``(right, left)`` in s (1/16 us resolution)."""
        return tuple(self._lib.fc_core_pulse_q4(self._core, side) / 16e6 for side in (0, 1))

    def set_supply(self, volts: float | None) -> None:
        """Record the supply voltage in V (None: not measured)."""
        self._lib.fc_core_set_supply(
            self._core, 0xFFFF if volts is None else min(0xFFFE, max(0, round(volts * 1000)))
        )

    def status(self) -> dict:
        """The robot's state and counters (the keys of :class:`FirmwareModel.status`)."""
        s = _CStatus()
        self._lib.fc_core_get_status(self._core, ctypes.byref(s))
        g = {name: getattr(s, name) for name in _STATUS_FIELDS}
        return _status_dict(
            epoch=g["epoch"],
            last_seq=g["last_seq"],
            status_seq=g["status_seq"],
            have_session=g["have_session"],
            fin_state=g["fin_state"],
            watchdog=g["watchdog"],
            limited=(g["limited_right"], g["limited_left"]),
            beat_us=g["beat_us"],
            since_valid_us=g["since_valid_us"],
            uptime_ms=g["uptime_ms"],
            supply_mv=g["supply_mv"],
            decoder=tuple(g[k] for k in _DECODER_FIELDS),
            counters={
                k: g[k] for k in ("accepted", "rejected", "stale", "lost", "sessions", "watchdog_trips")
            },
            authenticated=g["authenticated"],
            fingerprint=g["fingerprint"],
        )


class CFrameDecoder:
    """The C core's frame decoder alone (``fc_decoder``), for differential tests against
    ``FrameDecoder(statuses=False)``: ``feed(data) -> list[Command]`` and :attr:`stats`; with
    ``key`` in the authenticated mode."""

    def __init__(self, library=None, key: bytes | None = None):
        self._lib = load_library(library)
        self._dec = ctypes.create_string_buffer(self._lib.fc_decoder_size())
        self._lib.fc_decoder_init(self._dec)
        key = _check_key(key)
        if key is not None and self._lib.fc_decoder_set_key(self._dec, _bytes_arg(key), KEY_LEN) != 0:
            raise ValueError("fc_decoder_set_key refused the key")

    def feed(self, data: bytes) -> list[Command]:
        """Decode ``data``; returns the host frames completed by it."""
        data = bytes(data)
        if not data:
            return []
        room = len(data) // 12 + 1
        out = (_CCommand * room)()
        n = self._lib.fc_decoder_feed(self._dec, _bytes_arg(data), len(data), out, room)
        return [_command_of(out[k]) for k in range(min(n, room))]

    @property
    def stats(self) -> DecoderStats:
        """The counters the C decoder keeps (the others stay 0)."""
        s = _CDecoderStats()
        self._lib.fc_decoder_get_stats(self._dec, ctypes.byref(s))
        return DecoderStats(**{k: int(getattr(s, k)) for k in _DECODER_FIELDS})


def make_core(core: str = "auto", robot: RobotParams | None = None, watchdog_timeout: float = 1.5,
              key: bytes | None = None):  # fmt: skip
    """A robot core: ``"c"`` (:class:`FirmwareCore`, raises :class:`FirmwareUnavailableError` when
    not built), ``"python"`` (:class:`FirmwareModel`) or ``"auto"`` (C when built); with ``key``
    in the authenticated mode."""
    if core not in ("auto", "c", "python"):
        raise ValueError(f"core = {core!r} must be 'auto', 'c' or 'python'")
    if core == "python" or (core == "auto" and not core_available()):
        return FirmwareModel(robot, watchdog_timeout=watchdog_timeout, key=key)
    return FirmwareCore(robot, watchdog_timeout=watchdog_timeout, key=key)


def c_blake2s(data: bytes, key: bytes = b"", digest_size: int = 32, library=None) -> bytes:
    """The C core's BLAKE2s (``fc_blake2s``), for tests against :mod:`hashlib`."""
    lib = load_library(library)
    out = (ctypes.c_uint8 * digest_size)()
    lib.fc_blake2s(out, digest_size, _bytes_arg(key), len(key), _bytes_arg(data), len(data))
    return bytes(out)


def c_limits_fingerprint(limits: RobotLimits, library=None) -> int:
    """The C core's ``fc_limits_fingerprint``, for tests against :attr:`RobotLimits.fingerprint`."""
    lib = load_library(library)
    lim = _CLimits(**{name: getattr(limits, name) for name in RobotLimits.FIELDS})
    return int(lib.fc_limits_fingerprint(ctypes.byref(lim)))


def build_library(dest: str | os.PathLike | None = None, compiler: str | None = None) -> Path:
    """Compile ``firmware/core/fishcore.c`` into a shared library with the C compiler
    (``$CC``, else ``cc``/``gcc``) and return its path (in ``dest``, default a temporary
    folder). Raises :class:`FirmwareUnavailableError` when no compiler works."""
    cc = compiler or os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc")
    if not cc:
        raise FirmwareUnavailableError("no C compiler found (cc, gcc or $CC)")
    out_dir = Path(dest) if dest is not None else Path(tempfile.mkdtemp(prefix="fishcore-"))
    out_dir.mkdir(parents=True, exist_ok=True)
    out = out_dir / "libfishcore.so"
    cmd = [
        cc,
        "-std=c99",
        "-O2",
        "-fPIC",
        "-shared",
        "-Wall",
        "-Wextra",
        "-Werror",
        "-I",
        str(FIRMWARE_DIR / "core"),
        "-o",
        str(out),
        str(FIRMWARE_DIR / "core" / "fishcore.c"),
        "-lm",
    ]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120, check=False)
    except OSError as exc:
        raise FirmwareUnavailableError(f"C compiler {cc!r} does not run: {exc}") from None
    if proc.returncode != 0:
        raise FirmwareUnavailableError(f"compiling the firmware core failed:\n{proc.stderr}")
    return out


# --- shared test vectors -------------------------------------------------------------------
#: The link key of the shared test vectors and tests (the BLAKE2 reference test key 00 01 .. 1f):
#: public, never a robot's key.
TEST_KEY = bytes(range(KEY_LEN))


def _hex(b: bytes) -> str:
    return b.hex() if b else "-"


def _raw_frame(mtype: int, epoch: int, seq: int, payload: bytes, version: int = VERSION, crc=None,
               key: bytes | None = None, mac: bytes | None = None) -> bytes:  # fmt: skip
    """A raw frame; with ``key`` (or an explicit ``mac``) authenticated: type bit, MAC, CRC."""
    if key is not None or mac is not None:
        mtype |= TYPE_AUTH
    raw = bytes((version, mtype)) + epoch.to_bytes(4, "big") + seq.to_bytes(2, "big") + payload
    if key is not None or mac is not None:
        raw += frame_mac(key, raw) if mac is None else mac
    crc = crc16_ccitt_false(raw) if crc is None else crc
    return raw + crc.to_bytes(2, "big")


def _payload(counts) -> bytes:
    return b"".join(int(c).to_bytes(2, "big") for c in counts)


def generate_vectors() -> dict[str, str]:
    """The contents of ``firmware/test_vectors/*`` and ``firmware/port/robot_limits.h`` (a
    dict ``{relative path: text}``), deterministic (seed 20261212)."""
    rng = np.random.default_rng(20261212)
    head = "# generated by python -m fishlab.hardware.firmware --write-vectors; do not edit\n"
    files: dict[str, str] = {}

    # CRC-16/CCITT-FALSE
    lines = [head + "# <data hex or - for empty> <crc hex>"]
    datas = [b"123456789", b"", b"\x00", b"\xff" * 4]
    datas += [rng.integers(0, 256, int(n), dtype=np.uint8).tobytes() for n in (1, 2, 7, 20, 33, 100, 300)]
    lines += [f"{_hex(d)} {crc16_ccitt_false(d):04x}" for d in datas]
    files["test_vectors/crc.txt"] = "\n".join(lines) + "\n"

    # COBS edge cases: zero runs, 254-byte blocks
    nz = bytes(range(1, 256))
    cases = [
        b"",
        b"\x00",
        b"\x00\x00",
        b"\x11\x22\x00\x33",
        b"\x11\x22\x33\x44",
        b"\x11\x00\x00\x00",
        bytes(300),
        nz[:253],
        nz[:254],
        nz[:255] + b"\x01",
        nz[:254] + b"\x00",
        b"\x00" + nz[:254],
        nz[:253] + b"\x00",
        (nz[:254] * 2),
        (nz[:254] * 2)[:509],
        nz[:254] + b"\x00" + nz[:254],
    ]
    for n in (10, 60, 600):
        r = rng.integers(0, 256, n, dtype=np.uint8)
        r[rng.random(n) < 0.3] = 0
        cases.append(r.tobytes())
    lines = [head + "# <raw hex or -> <COBS encoding hex> (no delimiter)"]
    lines += [f"{_hex(c)} {cobs_encode(c).hex()}" for c in cases]
    files["test_vectors/cobs.txt"] = "\n".join(lines) + "\n"

    # frames: good ones (both sides encode and decode them), rejected ones (with the counter)
    robot = RobotParams.paper()
    good = [
        Command(seq=0, amp_right=0.3, amp_left=0.2, zeta=2.5, epoch=0),
        Command(
            seq=65535, amp_right=robot.amplitude_max, amp_left=0.0, zeta=robot.zeta_min, epoch=0xFFFFFFFF
        ),
        Command(seq=1234, amp_right=0.0, amp_left=robot.amplitude_max, zeta=robot.zeta_max, epoch=0x00010000),
        Command(
            seq=7,
            amp_right=math.pi / 2 - 1e-4,
            amp_left=0.0,
            zeta=0.05,
            bias=math.pi / 2,
            period=0.05,
            epoch=0x12345678,
        ),
        Command(
            seq=256, amp_right=0.0001, amp_left=0.0256, zeta=6.5, bias=0.5, period=60.0, epoch=0x00000100
        ),
        stop_command(0, 0),
        stop_command(65535, 0xFFFFFFFF),
        stop_command(0x0100, 0x00FF00FF),
    ]
    for _ in range(8):
        good.append(
            Command(
                seq=int(rng.integers(0, 65536)),
                amp_right=float(rng.uniform(0, 0.69)),
                amp_left=float(rng.uniform(0, 0.69)),
                zeta=float(rng.uniform(0.3, 3.5)),
                epoch=int(rng.integers(0, 2**32)),
            )
        )
    lines = [
        head + "# frame <type> <epoch> <seq> <amp_right> <amp_left> <zeta> <bias> <period> <wire hex>",
        "# reject <counter> <wire hex>: a fresh robot decoder returns nothing and counts it once",
    ]
    for c in good:
        q = c.quantised()
        counts = q.counts()
        mtype = TYPE_STOP if q.stop else TYPE_COMMAND
        lines.append(
            f"frame {mtype} {q.epoch} {q.seq} " + " ".join(map(str, counts)) + f" {encode_command(q).hex()}"
        )

    def wire(raw: bytes) -> str:
        return (b"\x00" + cobs_encode(raw) + b"\x00").hex()

    ok = _payload((3000, 2000, 25000, 7854, 1000))
    rejects = [
        ("crc_errors", wire(_raw_frame(TYPE_COMMAND, 5, 1, ok, crc=0x1234))),
        ("crc_errors", wire(_raw_frame(TYPE_STOP, 5, 2, b"", crc=0))),
        ("malformed", wire(_raw_frame(TYPE_COMMAND, 5, 3, ok, version=1))),
        ("malformed", wire(_raw_frame(0x05, 5, 4, ok))),
        ("malformed", wire(_raw_frame(TYPE_STATUS, 5, 5, bytes(23)))),  # a status is not for the robot
        ("malformed", wire(_raw_frame(TYPE_COMMAND, 5, 6, ok[:-1]))),  # wrong length
        ("malformed", wire(_raw_frame(TYPE_STOP, 5, 7, b"\x01"))),
        ("malformed", "00" + "05" + "1122" + "00"),  # a code byte past the end
        ("malformed", "00" + "01" * 41 + "00"),  # longer than the receive buffer
        ("malformed", "00" + "0203" + "00"),  # too short
        ("invalid", wire(_raw_frame(TYPE_COMMAND, 5, 8, _payload((15708, 0, 10000, 20000, 1000))))),
        ("invalid", wire(_raw_frame(TYPE_COMMAND, 5, 9, _payload((1000, 1000, 499, 7854, 1000))))),
        ("invalid", wire(_raw_frame(TYPE_COMMAND, 5, 10, _payload((1000, 1000, 10000, 0, 1000))))),
        ("invalid", wire(_raw_frame(TYPE_COMMAND, 5, 11, _payload((1000, 1000, 10000, 7854, 60001))))),
        ("invalid", wire(_raw_frame(TYPE_COMMAND, 5, 12, _payload((7855, 0, 10000, 7854, 1000))))),
        ("invalid", wire(_raw_frame(TYPE_COMMAND, 5, 13, _payload((0, 8000, 10000, 23416, 1000))))),
    ]
    lines += [f"reject {counter} {h}" for counter, h in rejects]
    # authenticated frames (TEST_KEY): good ones both sides encode and decode with the key ...
    lines.append("# aframe <type> <epoch> <seq> <amp_right> <amp_left> <zeta> <bias> <period> <wire hex>: "
                 "authenticated with test_vectors/key.txt")  # fmt: skip
    for c in good[:3] + good[5:7] + good[8:10]:
        q = c.quantised()
        mtype = TYPE_STOP if q.stop else TYPE_COMMAND
        lines.append(f"aframe {mtype} {q.epoch} {q.seq} " + " ".join(map(str, q.counts()))
                     + f" {encode_command(q, key=TEST_KEY).hex()}")  # fmt: skip
    # ... and the ones a decoder with the key (areject) or without one (reject) refuses
    signed = _raw_frame(TYPE_COMMAND, 5, 20, ok, key=TEST_KEY)
    forged_mac = bytes(b ^ 0xA5 for b in signed[18:26])
    flipped = bytearray(signed)
    flipped[9] ^= 0x01  # a payload bit flipped and the CRC made right: only the MAC can tell
    flipped = bytes(flipped[:-2]) + crc16_ccitt_false(bytes(flipped[:-2])).to_bytes(2, "big")
    other_key = bytes(range(1, KEY_LEN + 1))
    arejects = [
        ("bad_mac", wire(_raw_frame(TYPE_COMMAND, 5, 21, ok, mac=forged_mac))),  # a forged MAC
        ("bad_mac", wire(flipped)),
        ("bad_mac", wire(_raw_frame(TYPE_COMMAND, 5, 22, ok, key=other_key))),  # another robot's key
        ("bad_mac", wire(_raw_frame(TYPE_STOP, 5, 23, b"", mac=bytes(8)))),
        ("missing_mac", wire(_raw_frame(TYPE_COMMAND, 5, 24, ok))),  # a plain frame
        ("missing_mac", wire(_raw_frame(TYPE_STOP, 5, 25, b""))),
        ("malformed", wire(_raw_frame(TYPE_COMMAND, 5, 26, ok, mac=signed[18:22]))),  # the MAC cut short
        ("malformed", wire(_raw_frame(TYPE_COMMAND, 5, 27, ok + signed[18:26]))),  # a MAC, no type bit
        ("crc_errors", wire(signed[:-2] + b"\x12\x34")),
        ("invalid", wire(_raw_frame(TYPE_COMMAND, 5, 28, _payload((15708, 0, 10000, 20000, 1000)),
                                    key=TEST_KEY))),
    ]  # fmt: skip
    lines.append("# areject <counter> <wire hex>: a fresh robot decoder with the test key returns nothing, "
                 "counts it once")  # fmt: skip
    lines += [f"areject {counter} {h}" for counter, h in arejects]
    lines += [f"reject unkeyed_mac {wire(signed)}",
              f"reject unkeyed_mac {wire(_raw_frame(TYPE_STOP, 5, 29, b'', key=TEST_KEY))}"]  # fmt: skip
    files["test_vectors/frames.txt"] = "\n".join(lines) + "\n"

    # BLAKE2s (RFC 7693): C's fc_blake2s against hashlib
    lines = [head + "# <key hex or -> <digest bytes> <data hex or -> <digest hex> (hashlib.blake2s)"]
    for key, size, data in [
        (b"", 32, b"abc"),  # RFC 7693, appendix B
        (TEST_KEY, 32, b""), (TEST_KEY, 32, b"\x00"),  # the BLAKE2 reference's keyed test values
        (TEST_KEY, 8, signed[:18]),  # a command frame's MAC
        (b"", 4, RobotLimits.from_robot(robot).payload()[:20]),  # the limits fingerprint
        *[(TEST_KEY, 8, bytes(n % 256 for n in range(m))) for m in (1, 47, 63, 64, 65, 128, 129, 300)],
        *[(rng.bytes(k), d, rng.bytes(m))
          for k, d, m in ((1, 1, 5), (16, 16, 70), (31, 20, 200), (32, 32, 64))],
    ]:  # fmt: skip
        digest = hashlib.blake2s(data, key=key, digest_size=size).digest()
        lines.append(f"{_hex(key)} {size} {_hex(data)} {digest.hex()}")
    files["test_vectors/blake2s.txt"] = "\n".join(lines) + "\n"
    files["test_vectors/key.txt"] = (head + "# the test key of the authenticated vectors (public; never a "
                                     "robot's key)\n" + TEST_KEY.hex() + "\n")  # fmt: skip

    # status frames (a limits frame after every fourth: sequence numbers divisible by 4)
    lines = [
        head + "# status <plain|auth> <epoch> <seq> <last_seq> <fin_state> <watchdog> <flags> "
        "<watchdog_left_ms> <supply_mv> <uptime_ms> <accepted> <bad> <rejected> <stale> <lost> "
        "<auth_failures> <fingerprint> <wire hex>",
        "# (the wire bytes of fc_core_status_frame: the status frame, then the limits frame of "
        "test_vectors/limits.txt when the sequence number is divisible by 4; auth: with the test key)",
    ]  # fmt: skip
    fp = RobotLimits.from_robot(robot).fingerprint
    statuses = [
        ("plain", 0, 0, 0, 0, 0, 0, 0, 0xFFFF, 0, 0, 0, 0, 0, 0, 0, fp),
        ("plain", 0xDEADBEEF, 17, 4242, 1, 1, 1, 1499, 0xFFFF, 123456, 4243, 3, 1, 2, 5, 6, fp),
        ("plain", 0xFFFFFFFF, 65535, 65535, 3, 2, 7, 0, 7400, 0xFFFFFFFF, 65535, 65535, 65535, 65535, 65535,
         65535, 0xFFFFFFFF),
        ("plain", 0x00000001, 256, 0, 2, 0, 1, 0, 0, 1000, 1, 0, 0, 0, 0, 0, 0x01020304),
        ("auth", 0x6A1B2C3D, 18, 77, 1, 1, 1, 900, 0xFFFF, 5000, 70, 0, 0, 0, 1, 2, fp),
        ("auth", 0x6A1B2C3D, 20, 78, 2, 0, 1, 0, 0xFFFF, 5250, 71, 0, 0, 0, 1, 2, fp),
    ]  # fmt: skip
    lim = RobotLimits.from_robot(robot)
    for mode, *s in statuses:
        rec = Status(
            epoch=s[0],
            seq=s[1],
            last_seq=s[2],
            fin_state=s[3],
            watchdog=s[4],
            flags=s[5],
            watchdog_left=s[6] / 1000,
            supply_voltage=None if s[7] == 0xFFFF else s[7] / 1000,
            uptime=s[8] / 1000,
            accepted=s[9],
            bad_frames=s[10],
            rejected=s[11],
            stale=s[12],
            lost=s[13],
            auth_failures=s[14],
            fingerprint=s[15],
        )
        key = TEST_KEY if mode == "auth" else None
        wire_bytes = encode_status(rec, key)
        if s[1] % LIMITS_EVERY == 0:
            wire_bytes += encode_limits(lim, s[0], s[1], key)
        lines.append(f"status {mode} " + " ".join(map(str, s)) + f" {wire_bytes.hex()}")
    files["test_vectors/status.txt"] = "\n".join(lines) + "\n"

    # eq. (9) beat samples: fishlab.fins.fin_angle at given times
    lines = [
        head + "# <gamma0 rad> <gammaA rad> <period s> <zeta> <tau s> <angle rad> (fishlab.fins.fin_angle)"
    ]
    for g0, ga, tp, z in [
        (robot.gamma0, 0.0, 1.0, 1.0),
        (robot.gamma0, math.radians(10), 1.0, 1.0),
        (robot.gamma0, robot.amplitude_max, 1.0, robot.zeta_min),
        (robot.gamma0, robot.amplitude_max, 1.0, robot.zeta_max),
        (robot.gamma0, math.radians(25), 0.5, 2.0),
        (1.2, 0.3, 2.0, 0.7),
    ]:
        beat = FinBeat(g0, ga, tp, z)
        taus = sorted({*np.linspace(0.0, tp, 24, endpoint=False).tolist(), beat.power_time, tp * (1 - 1e-6)})
        lines += [
            f"{g0:.17g} {ga:.17g} {tp:.17g} {z:.17g} {t:.17g} {float(fin_angle(t, beat)):.17g}" for t in taus
        ]
    files["test_vectors/beats.txt"] = "\n".join(lines) + "\n"

    # the robot's limits (data/robot.toml) for the C tests and the dsPIC build
    files["test_vectors/limits.txt"] = (head + "".join(f"{n} {getattr(lim, n)}\n" for n in RobotLimits.FIELDS)
                                        + f"fingerprint {lim.fingerprint}\n")  # fmt: skip
    units = [
        "1e-4 rad",
        "1e-4",
        "1e-4",
        "1e-4 rad",
        "1e-4 rad",
        "1e-3 s",
        "1e-3 s",
        "1e-4 rad",
        "1e-4 rad",
        "1e-4 rad",
        "us",
        "us",
    ]
    body = "".join(
        f"    {getattr(lim, n)}u{'l' if n.endswith('_us') else ''}, /* {n}, {u} */ \\\n"
        for n, u in zip(RobotLimits.FIELDS, units, strict=True)
    )
    files["port/robot_limits.h"] = (
        "/* Generated by `python -m fishlab.hardware.firmware --write-vectors` from data/robot.toml\n"
        " * (RobotLimits.from_robot); do not edit: tests check it equals a fresh generation. */\n"
        "#ifndef FISH_ROBOT_LIMITS_H\n#define FISH_ROBOT_LIMITS_H\n\n"
        "#define FISH_ROBOT_LIMITS_INIT { \\\n" + body + "}\n\n"
        "/* The limits fingerprint the status frames carry (fc_limits_fingerprint of the limits above;\n"
        " * the core computes it at start-up, the port test checks the two agree). */\n"
        f"#define FISH_ROBOT_FINGERPRINT {lim.fingerprint:#010x}ul\n\n#endif\n"
    )
    return files


def write_vectors(root: str | os.PathLike | None = None) -> list[Path]:
    """Write :func:`generate_vectors` under ``root`` (default ``firmware/``); returns the paths."""
    root = Path(root) if root is not None else FIRMWARE_DIR
    written = []
    for rel, text in generate_vectors().items():
        path = root / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text, encoding="utf-8")
        written.append(path)
    return written


def key_header(key_file, out) -> Path:
    """Write the C header that provisions the link key in ``key_file`` (:func:`load_key`) into
    a firmware build: ``#define FISH_LINK_KEY_INIT { 0x.., ... }`` (``firmware/README.md``:
    build with ``-DFISH_AUTHENTICATED`` and this header's folder on the include path). The
    header holds the key: ``out`` must lie outside the repository, and is written readable by
    its owner only; an existing file is not overwritten."""
    from fishlab.config import CHECKOUT, ParameterError

    key = load_key(key_file)
    out = Path(out).expanduser()
    if CHECKOUT is not None and out.resolve().is_relative_to(CHECKOUT.resolve()):
        raise ParameterError(f"{out}: the key header is never written inside the repository ({CHECKOUT})")
    body = ", ".join(f"0x{b:02x}u" for b in key)
    text = ("/* The robot's link key (generated by python -m fishlab.hardware.firmware --key-header from "
            f"{Path(key_file).name}).\n * Secret: keep it outside the repository. */\n"
            "#ifndef FISH_ROBOT_KEY_H\n#define FISH_ROBOT_KEY_H\n\n"
            f"#define FISH_LINK_KEY_INIT {{ {body} }}\n\n#endif\n")  # fmt: skip
    out.parent.mkdir(parents=True, exist_ok=True)
    try:
        fd = os.open(out, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except FileExistsError:
        raise ParameterError(f"{out}: exists; not overwritten") from None
    with os.fdopen(fd, "w", encoding="ascii") as fh:
        fh.write(text)
    return out


def main(argv=None) -> int:
    """``python -m fishlab.hardware.firmware``: write or check the shared test vectors; make a
    link key and its C header."""
    parser = argparse.ArgumentParser(
        prog="python -m fishlab.hardware.firmware", description=__doc__.split("\n")[0]
    )
    parser.add_argument(
        "--write-vectors", action="store_true", help="write firmware/test_vectors and robot_limits.h"
    )
    parser.add_argument(
        "--check-vectors", action="store_true", help="exit 1 unless the committed vectors are fresh"
    )
    parser.add_argument("--root", default=None, help="firmware folder (default: the repository's)")
    parser.add_argument("--new-key", metavar="PATH", default=None,
                        help="write a fresh random link key to PATH (outside the repository, mode 600)")
    parser.add_argument("--key-header", nargs=2, metavar=("KEYFILE", "HEADER"), default=None,
                        help="write the C header (FISH_LINK_KEY_INIT) provisioning KEYFILE's key into a "
                        "firmware build; HEADER outside the repository")  # fmt: skip
    args = parser.parse_args(argv)
    root = Path(args.root) if args.root else FIRMWARE_DIR
    if args.new_key or args.key_header:
        from fishlab.config import ParameterError

        try:
            if args.new_key:
                print(f"link key: {new_key_file(args.new_key)}")
            if args.key_header:
                print(f"key header: {key_header(*args.key_header)}")
        except ParameterError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        return 0
    if args.write_vectors:
        for path in write_vectors(root):
            print(path)
        return 0
    if args.check_vectors:
        stale = [
            rel
            for rel, text in generate_vectors().items()
            if not (root / rel).exists() or (root / rel).read_text(encoding="utf-8") != text
        ]
        for rel in stale:
            print(f"stale: {root / rel}")
        return 1 if stale else 0
    print(f"C core: {'built, ' + str(library_path()) if core_available() else 'not built'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
