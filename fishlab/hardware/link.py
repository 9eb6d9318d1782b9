"""The radio link to the robot: a versioned binary frame, its decoders, and the serial port.

The paper's host computes the fin-beat parameters once per second (``t_s = 1 s``) and sends them
over an XBee radio to the robot's dsPIC30F6014 (section IV-A). The XBee modules run in
*transparent* mode: they forward a byte stream, so one ``write`` is not one radio packet and the
robot may receive a frame in any number of pieces, joined to pieces of other frames, with bytes
lost or corrupted. The decoders therefore work on a stream. The robot's side of this protocol is
the C firmware core in ``firmware/`` (``firmware/PROTOCOL.md`` repeats these tables); its Python
twin is :class:`fishlab.hardware.firmware.FirmwareModel`.

Protocol version 2 (the default; all multi-byte integers big-endian)
--------------------------------------------------------------------

On the wire every frame is ``0x00, COBS(raw frame), 0x00``: Consistent Overhead Byte Stuffing
(:func:`cobs_encode`) removes every zero byte from the raw frame, so a zero only ever delimits
frames. A receiver collects the bytes between two zeros and decodes them as one frame; an empty
frame (two zeros in a row) is ignored. Because no frame can contain a delimiter, no byte
sequence inside a frame (a payload that happens to look like a stop frame) is ever taken for a
frame, and a damaged frame (a byte lost, even its last CRC byte) costs only itself: the next
delimiter ends it. The leading zero also ends whatever garbage preceded it, so a frame whose
trailing zero was lost is still recovered at the next frame's leading zero. For raw frames shorter
than 254 bytes (all of them) COBS adds exactly one byte.

Raw frame:

====== ====== ==========================================================================
offset bytes  field
====== ====== ==========================================================================
0      1      protocol version ``0x02`` (:data:`VERSION`)
1      1      type: ``0x01`` fin command (host -> robot, 10-byte payload), ``0x02`` stop
              (host -> robot, no payload), ``0x81`` status (robot -> host, 29-byte payload),
              ``0x82`` limits (robot -> host, 28-byte payload); bit 6 (:data:`TYPE_AUTH`)
              set: an authenticated frame
2      4      session epoch, uint32: chosen by the host per session (a :class:`RobotLink`);
              a robot frame carries the epoch the robot follows (0 before any host)
6      2      sequence number, uint16: incremented by the sender per frame, wraps at 65536
8      n      payload (below); its length is fixed by the type
8+n    8      authenticated frames only: the MAC (:func:`frame_mac`, keyed BLAKE2s) of
              bytes 0 .. 7+n
end-2  2      CRC-16/CCITT-FALSE over every byte before it
====== ====== ==========================================================================

Sizes on the wire (delimiters included): fin command 23 bytes (raw 20), stop 13 (raw 10),
status 42 (raw 39), limits 41 (raw 38); authenticated frames 8 bytes more. The robot drops a
run of more than 40 non-zero bytes whole, the host one of more than 48.

Fin-command payload (type ``0x01``), five uint16 fixed-point fields:

=============  ==============  =====================================================
field          unit on wire    meaning (Python side in rad, s)
=============  ==============  =====================================================
``amp_right``  1e-4 rad        right fin amplitude ``gamma_AR`` (eq. 9)
``amp_left``   1e-4 rad        left fin amplitude ``gamma_AL``
``zeta``       1e-4            power-to-recovery ratio ``zeta_f`` (both fins)
``bias``       1e-4 rad        fin bias ``gamma_0`` (both fins)
``period``     1e-3 s          fin-beat period ``T_p``
=============  ==============  =====================================================

A stop frame (type ``0x02``) has no payload: both fins go to neutral (zero amplitude, held at
the robot's bias).

Status payload (type ``0x81``, robot -> host, sent at 4 Hz; its sequence number counts status
frames):

====== ====== ==========================================================================
offset bytes  field
====== ====== ==========================================================================
0      2      last sequence number obeyed or refused in order (0 before any)
2      1      fin state: 0 neutral (start), 1 beating, 2 stopped, 3 neutral by the watchdog
3      1      watchdog: 0 disarmed, 1 armed, 2 tripped
4      1      flags: bit 0 a session (epoch) is known, bit 1 / bit 2 the right / left servo
              was rate-limited on the last tick
5      2      watchdog time left, ms (0 unless armed)
7      2      supply voltage, mV; ``0xFFFF`` = not measured
9      4      robot uptime, ms
13     2      frames obeyed (low 16 bits of the counter)
15     2      frames with a bad CRC or malformed
17     2      frames refused: out of the protocol bounds or this robot's limits
19     2      stale frames: duplicates, older sequence numbers, an earlier epoch
21     2      sequence numbers lost within the epoch
23     2      frames failing authentication (a wrong MAC, none while the robot has a key, one
              while it has none)
25     4      limits fingerprint (:attr:`RobotLimits.fingerprint`: BLAKE2s, 4-byte digest, of
              the robot-file limits the firmware was built with)
====== ====== ==========================================================================

Limits payload (type ``0x82``, after every fourth status frame and the one that answers a new
session): :meth:`RobotLimits.payload`, ten uint16 limits then two uint32 timings
(:class:`LimitsReport`).

Authenticated mode (``key=``; ``firmware/PROTOCOL.md`` has the reasons): every frame carries
:func:`frame_mac`, keyed BLAKE2s with an 8-byte digest under the 32-byte link key, over header
and payload; a receiver with a key takes only frames with a valid MAC (``missing_mac``,
``bad_mac`` otherwise), one without a key none with a MAC (``unkeyed_mac``). The robot then
takes a new session's epoch only when it is ahead of its current one. The key lives in a file
outside the repository (:func:`load_key`, ``$FISHLAB_LINK_KEY_FILE`` or ``[link] key_file`` of
``data/live.toml``).

The host listens (:meth:`RobotLink.handshake`, :class:`StatusMonitor`): before the first fin
command it waits for a status frame echoing its epoch and checks the robot's limits
fingerprint against its robot file; during a session a foreign epoch, a rising ``stale`` or
``rejected`` count, or a frame not taken within ``t_s`` stop it.

CRC: CRC-16/CCITT-FALSE (polynomial 0x1021, initial value 0xFFFF, no reflection, no final
XOR; check value ``0x29B1`` for the ASCII bytes ``"123456789"``), computed with
:func:`binascii.crc_hqx`. Its Hamming distance is 4 for frames of this size, so every raw frame
with 1 to 3 flipped bits is rejected.

Ordering (what the robot obeys): the first valid frame sets the session epoch. In that epoch a
frame is obeyed only when its sequence number is ahead of the last one, ``0 < (seq - last) mod
65536 < 32768``: a duplicate, or a late copy of a command sent before a stop, is never obeyed.
A frame with a new epoch is a new host session (a host restart, numbering from 0 again): it is
obeyed, the old epoch is retired (the robot remembers the last 4) and nothing is counted lost,
and the robot answers at once with a status frame. Frames of a retired epoch are never obeyed
(authenticated: a new epoch must be ahead of the current one).

Values are checked three times: :class:`Command` refuses non-finite or out-of-range values (so
a NaN never becomes bytes), every receiver refuses values outside the protocol bounds that
arrive with a valid CRC (counted ``invalid``), and the robot refuses commands beyond its own
limits (:class:`RobotLimits`; :func:`accept_on_robot`).

Protocol version 1 (decoded, no longer sent)
--------------------------------------------

Captures and old robots speak version 1: ``0xA5`` (:data:`START`), payload length, version
``0x01``, type, sequence number (uint16), the same payload, CRC-16/CCITT-FALSE over everything
but the start byte; no byte stuffing and no epoch (18 bytes for a command, 8 for a stop).
``FrameDecoder(version=1)`` decodes it (:func:`encode_command_v1` writes it, for tests and
tools). Without stuffing, a command's payload can contain a whole valid stop frame; fed one byte
at a time the version-1 decoder takes that stop and loses the command (the reason for version 2),
and a damaged frame holds the decoder until enough bytes of the next frame arrive to refute it.
"""

from __future__ import annotations

import atexit
import binascii
import hashlib
import hmac
import math
import os
import secrets
import time
import weakref
from dataclasses import dataclass
from pathlib import Path

from fishlab.params import FinBeat, RobotParams

__all__ = [
    "VERSION",
    "VERSION_1",
    "START",
    "TYPE_COMMAND",
    "TYPE_STOP",
    "TYPE_STATUS",
    "TYPE_LIMITS",
    "TYPE_AUTH",
    "MAC_LEN",
    "KEY_LEN",
    "COMMAND_FRAME_SIZE",
    "STOP_FRAME_SIZE",
    "STATUS_FRAME_SIZE",
    "LIMITS_FRAME_SIZE",
    "MAX_ENCODED_FRAME",
    "MAX_ENCODED_STATUS",
    "STATUS_PERIOD",
    "LIMITS_EVERY",
    "AMPLITUDE_UNIT",
    "ZETA_UNIT",
    "BIAS_UNIT",
    "PERIOD_UNIT",
    "FIN_STATES",
    "WATCHDOG_STATES",
    "accept_on_robot",
    "check_robot_limits",
    "cobs_decode",
    "cobs_encode",
    "crc16_ccitt_false",
    "frame_mac",
    "Command",
    "RobotLimits",
    "LimitsReport",
    "Status",
    "stop_command",
    "encode_command",
    "encode_command_v1",
    "encode_limits",
    "encode_status",
    "DecoderStats",
    "FrameDecoder",
    "LinkError",
    "RobotCheckError",
    "RobotLink",
    "SessionStart",
    "StatusMonitor",
    "KEY_FILE_ENV",
    "configured_key_file",
    "load_key",
    "new_key_file",
]

VERSION = 0x02
VERSION_1 = 0x01
#: Start byte of a version-1 frame.
START = 0xA5
TYPE_COMMAND = 0x01
TYPE_STOP = 0x02
TYPE_STATUS = 0x81
TYPE_LIMITS = 0x82
#: Type bit of an authenticated frame (``0x41``, ``0x42``, ``0xC1``, ``0xC2``): the raw frame is
#: header, payload, an 8-byte MAC over header and payload (:func:`frame_mac`), then the CRC.
TYPE_AUTH = 0x40
#: Bytes of the frame MAC (keyed BLAKE2s with an 8-byte digest).
MAC_LEN = 8
#: Bytes of a link key.
KEY_LEN = 32
#: Payload length fixed per message type (bytes).
PAYLOAD_LENGTH = {TYPE_COMMAND: 10, TYPE_STOP: 0, TYPE_STATUS: 29, TYPE_LIMITS: 28}
_HEADER = 8  # version, type, epoch (4), seq (2)
_CRC = 2
_RAW_LENGTH = {t: _HEADER + n + _CRC for t, n in PAYLOAD_LENGTH.items()}
_RAW_LENGTH.update({t | TYPE_AUTH: n + MAC_LEN for t, n in list(_RAW_LENGTH.items())})
_HOST_TYPES = frozenset((TYPE_COMMAND, TYPE_STOP))
#: Wire sizes in bytes, delimiters included (COBS adds one byte to frames under 254 bytes); an
#: authenticated frame is :data:`MAC_LEN` bytes longer.
COMMAND_FRAME_SIZE = _RAW_LENGTH[TYPE_COMMAND] + 3
STOP_FRAME_SIZE = _RAW_LENGTH[TYPE_STOP] + 3
STATUS_FRAME_SIZE = _RAW_LENGTH[TYPE_STATUS] + 3
LIMITS_FRAME_SIZE = _RAW_LENGTH[TYPE_LIMITS] + 3
#: Longest run of non-zero bytes the robot keeps (the firmware's receive buffer): the host's
#: frames, authenticated ones included (29 bytes encoded), fit with margin.
MAX_ENCODED_FRAME = 40
#: Longest run of non-zero bytes the host keeps: an authenticated status frame (48 bytes encoded).
MAX_ENCODED_STATUS = _RAW_LENGTH[TYPE_STATUS | TYPE_AUTH] + 1
#: Interval of the robot's status frames in s (4 Hz).
STATUS_PERIOD = 0.25
#: A limits frame follows every LIMITS_EVERY-th status frame (1 Hz) and the status frame that
#: answers a new session.
LIMITS_EVERY = 4

#: Fixed-point units on the wire (rad, -, rad, s per count).
AMPLITUDE_UNIT = 1e-4
ZETA_UNIT = 1e-4
BIAS_UNIT = 1e-4
PERIOD_UNIT = 1e-3

FIN_STATES = ("neutral", "beating", "stopped", "watchdog")
WATCHDOG_STATES = ("disarmed", "armed", "tripped")

# Protocol-level bounds (any robot); a robot's own servo limits are checked on top of these.
_AMPLITUDE_MAX = math.pi / 2  # rad
_ZETA_RANGE = (0.05, 6.5)  # -
_PERIOD_RANGE = (0.05, 60.0)  # s

# The default bias and period: this project's robot (data/robot.toml).
_PAPER_ROBOT = RobotParams.paper()


def crc16_ccitt_false(data: bytes) -> int:
    """CRC-16/CCITT-FALSE of ``data`` (poly 0x1021, init 0xFFFF; ``"123456789"`` -> 0x29B1)."""
    return binascii.crc_hqx(data, 0xFFFF)


def _check_key(key) -> bytes | None:
    if key is None:
        return None
    if not isinstance(key, bytes | bytearray) or len(key) != KEY_LEN:
        raise ValueError(f"a link key is {KEY_LEN} bytes, got {type(key).__name__} of length "
                         f"{len(key) if isinstance(key, bytes | bytearray) else '?'}")  # fmt: skip
    return bytes(key)


def frame_mac(key: bytes, data: bytes) -> bytes:
    """The MAC of an authenticated frame: keyed BLAKE2s (RFC 7693) of ``data`` (the raw frame's
    header and payload) with the :data:`KEY_LEN`-byte link ``key`` and an :data:`MAC_LEN`-byte
    digest (``hashlib.blake2s(data, key=key, digest_size=8)``)."""
    return hashlib.blake2s(data, key=key, digest_size=MAC_LEN).digest()


def cobs_encode(data: bytes) -> bytes:
    """Consistent Overhead Byte Stuffing of ``data``: the result has no zero byte.

    Canonical COBS: each block is a code byte ``k`` (1..255) followed by ``k - 1`` data bytes
    and, when ``k < 255`` and more follows, an implied zero; a block that fills up (``k = 255``)
    at the very end of the input is not followed by an empty block. ``n`` bytes become at most
    ``n + ceil(n / 254)`` bytes (one extra byte for ``n < 254``). No delimiter is added.
    """
    out = bytearray(b"\x00")
    code_at, code = 0, 1
    n = len(data)
    for i, byte in enumerate(data):
        if byte:
            out.append(byte)
            code += 1
        if not byte or code == 0xFF:
            out[code_at] = code
            code = 1
            if not byte or i + 1 < n:
                code_at = len(out)
                out.append(0)
            else:
                return bytes(out)
    out[code_at] = code
    return bytes(out)


def cobs_decode(data: bytes) -> bytes | None:
    """Inverse of :func:`cobs_encode`; None when ``data`` is no valid COBS encoding (a zero
    byte, or a code byte pointing past the end)."""
    out = bytearray()
    i, n = 0, len(data)
    while i < n:
        code = data[i]
        i += 1
        if code == 0 or code - 1 > n - i:
            return None
        block = data[i : i + code - 1]
        if 0 in block:
            return None
        out += block
        i += code - 1
        if code != 0xFF and i < n:
            out.append(0)
    return bytes(out)


def _finite_number(value) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


@dataclass(frozen=True)
class Command:
    """One message from host to robot: a fin command or, with ``stop=True``, a stop.

    Attributes
    ----------
    seq : int
        Sequence number, 0 .. 65535.
    amp_right, amp_left : float
        Fin amplitudes ``gamma_AR``, ``gamma_AL`` in rad, in ``[0, pi/2]`` (eq. 9).
    zeta : float
        Power-to-recovery ratio ``zeta_f`` (both fins), in ``[0.05, 6.5]``.
    bias : float
        Fin bias ``gamma_0`` in rad (both fins); the fin sweeps ``bias +- amplitude``, which must
        stay in ``[0, pi]``. Default: ``data/robot.toml``.
    period : float
        Fin-beat period ``T_p`` in s, in ``[0.05, 60]``. Default: ``data/robot.toml``.
    stop : bool
        A stop message (fins to neutral); the fin fields are then zero amplitudes.
    epoch : int
        Session epoch, 0 .. 2**32 - 1 (protocol v2; :class:`RobotLink` draws one per session).

    Raises
    ------
    ValueError
        On a non-finite or out-of-range field, naming it.
    """

    seq: int
    amp_right: float = 0.0
    amp_left: float = 0.0
    zeta: float = 1.0
    bias: float = _PAPER_ROBOT.gamma0
    period: float = _PAPER_ROBOT.period
    stop: bool = False
    epoch: int = 0

    def __post_init__(self):
        _validate(self)

    def quantised(self) -> Command:
        """This command as the receiver decodes it (fields rounded to the wire units)."""
        return _decode_payload(self.seq, TYPE_STOP if self.stop else TYPE_COMMAND, _payload(self), self.epoch)

    def counts(self) -> tuple[int, int, int, int, int]:
        """The wire counts ``(amp_right, amp_left, zeta, bias, period)`` (zeros for a stop)."""
        return _counts(self)


def stop_command(seq: int = 0, epoch: int = 0) -> Command:
    """A stop message: both fins to neutral (zero amplitude)."""
    return Command(seq=seq, stop=True, epoch=epoch)


def _validate(cmd: Command) -> None:
    if not isinstance(cmd.seq, int) or isinstance(cmd.seq, bool) or not 0 <= cmd.seq <= 0xFFFF:
        raise ValueError(f"Command.seq = {cmd.seq!r} must be an integer in [0, 65535]")
    if not isinstance(cmd.epoch, int) or isinstance(cmd.epoch, bool) or not 0 <= cmd.epoch <= 0xFFFFFFFF:
        raise ValueError(f"Command.epoch = {cmd.epoch!r} must be an integer in [0, 2**32 - 1]")
    if not isinstance(cmd.stop, bool):
        raise ValueError(f"Command.stop = {cmd.stop!r} must be a bool")
    for name in ("amp_right", "amp_left", "zeta", "bias", "period"):
        value = getattr(cmd, name)
        if not _finite_number(value):
            raise ValueError(f"Command.{name} = {value!r} must be a finite number")
    for name in ("amp_right", "amp_left"):
        value = getattr(cmd, name)
        if not 0.0 <= value <= _AMPLITUDE_MAX:
            raise ValueError(f"Command.{name} = {value!r} rad outside [0, pi/2]")
        if cmd.bias - value < 0.0 or cmd.bias + value > math.pi:
            raise ValueError(
                f"Command: bias +- {name} = [{cmd.bias - value!r}, {cmd.bias + value!r}] rad "
                "leaves [0, pi]"
            )
    if not _ZETA_RANGE[0] <= cmd.zeta <= _ZETA_RANGE[1]:
        raise ValueError(f"Command.zeta = {cmd.zeta!r} outside {list(_ZETA_RANGE)}")
    if not 0.0 < cmd.bias < math.pi:
        raise ValueError(f"Command.bias = {cmd.bias!r} rad outside (0, pi)")
    if not _PERIOD_RANGE[0] <= cmd.period <= _PERIOD_RANGE[1]:
        raise ValueError(f"Command.period = {cmd.period!r} s outside {list(_PERIOD_RANGE)}")
    if cmd.stop and (cmd.amp_right != 0.0 or cmd.amp_left != 0.0):
        raise ValueError("a stop Command has zero amplitudes")


def _round_count(value: float, unit: float) -> int:
    """``value / unit`` rounded half up: a value's wire count, a limit's count."""
    return math.floor(value / unit + 0.5)


@dataclass(frozen=True)
class RobotLimits:
    """A robot's limits in wire counts, as the firmware checks them (``fc_limits`` in C).

    Each limit of ``data/robot.toml`` is rounded to its wire unit (:func:`_round_count`); a
    command is within the limits when its counts are, and its fin sweep ``bias +- amplitude``
    may pass the servo range by one count (the rounding of bias plus amplitude). The bias and
    the period are fixed on this robot (``[fin_beat]`` of ``data/robot.toml``): their range is
    that one value.

    Attributes
    ----------
    amp_max : 1e-4 rad.  zeta_min, zeta_max : 1e-4.  bias_min, bias_max : 1e-4 rad.
    period_min, period_max : 1e-3 s.  servo_min, servo_max : 1e-4 rad.
    neutral : 1e-4 rad, the fins' rest angle (the bias).
    watchdog_us : int, us without a valid command before the fins go neutral (1.5 s).
    status_period_us : int, us between status frames (0.25 s).
    """

    amp_max: int
    zeta_min: int
    zeta_max: int
    bias_min: int
    bias_max: int
    period_min: int
    period_max: int
    servo_min: int
    servo_max: int
    neutral: int
    watchdog_us: int = 1_500_000
    status_period_us: int = 250_000

    FIELDS = ("amp_max", "zeta_min", "zeta_max", "bias_min", "bias_max", "period_min", "period_max",
              "servo_min", "servo_max", "neutral", "watchdog_us", "status_period_us")  # fmt: skip
    #: Units of :attr:`FIELDS` on the wire (for messages).
    UNITS = ("1e-4 rad", "1e-4", "1e-4", "1e-4 rad", "1e-4 rad", "1e-3 s", "1e-3 s", "1e-4 rad", "1e-4 rad",
             "1e-4 rad", "us", "us")  # fmt: skip
    #: The fields from the robot file (``data/robot.toml``), those the fingerprint covers; the two
    #: timings are the firmware's own.
    ROBOT_FILE_FIELDS = FIELDS[:10]

    def payload(self) -> bytes:
        """The limits frame's payload: the ten uint16 fields then the two uint32 timings (28 bytes,
        big-endian)."""
        return b"".join(getattr(self, n).to_bytes(2 if n in self.ROBOT_FILE_FIELDS else 4, "big")
                        for n in self.FIELDS)  # fmt: skip

    @classmethod
    def from_payload(cls, payload: bytes) -> RobotLimits:
        """Inverse of :meth:`payload`."""
        values = [int.from_bytes(payload[2 * k : 2 * k + 2], "big") for k in range(10)]
        values += [int.from_bytes(payload[20:24], "big"), int.from_bytes(payload[24:28], "big")]
        return cls(*values)

    @property
    def fingerprint(self) -> int:
        """The status frame's limits fingerprint: BLAKE2s with a 4-byte digest (read big-endian)
        of the ten robot-file fields as :meth:`payload` writes them (``fc_limits_fingerprint``)."""
        return int.from_bytes(hashlib.blake2s(self.payload()[:20], digest_size=4).digest(), "big")

    def differences(self, other: RobotLimits) -> list[str]:
        """``"name: robot R, here H (unit)"`` for every field of ``other`` (the robot's) that
        differs from this one's."""
        return [f"{n} {getattr(other, n)} on the robot, {getattr(self, n)} here ({u})"
                for n, u in zip(self.FIELDS, self.UNITS, strict=True)
                if getattr(self, n) != getattr(other, n)]  # fmt: skip

    @classmethod
    def from_robot(cls, robot: RobotParams, watchdog_timeout: float = 1.5,
                   status_period: float = STATUS_PERIOD) -> RobotLimits:  # fmt: skip
        """The limits of ``robot`` (rad, s) in wire counts; timeouts in s."""
        for name, value in (("watchdog_timeout", watchdog_timeout), ("status_period", status_period)):
            if not (_finite_number(value) and 0 < value < 4000):
                raise ValueError(f"RobotLimits: {name} = {value!r} s must be in (0, 4000)")
        bias = _round_count(robot.gamma0, BIAS_UNIT)
        period = _round_count(robot.period, PERIOD_UNIT)
        return cls(
            amp_max=_round_count(robot.amplitude_max, AMPLITUDE_UNIT),
            zeta_min=_round_count(robot.zeta_min, ZETA_UNIT),
            zeta_max=_round_count(robot.zeta_max, ZETA_UNIT),
            bias_min=bias,
            bias_max=bias,
            period_min=period,
            period_max=period,
            servo_min=_round_count(robot.servo_min, BIAS_UNIT),
            servo_max=_round_count(robot.servo_max, BIAS_UNIT),
            neutral=bias,
            watchdog_us=round(watchdog_timeout * 1e6),
            status_period_us=round(status_period * 1e6),
        )

    def refusal(self, cmd: Command) -> str | None:
        """Why the robot refuses ``cmd`` (a message naming the field), or None if it obeys it."""
        if cmd.stop:
            return None
        a_r, a_l, z, b, p = _counts(cmd)
        amp = max(a_r, a_l)
        if amp > self.amp_max:
            return f"amplitude {amp}e-4 rad exceeds amplitude_max {self.amp_max}e-4 rad"
        if not self.zeta_min <= z <= self.zeta_max:
            return f"zeta {z}e-4 outside [zeta_min, zeta_max] = [{self.zeta_min}, {self.zeta_max}]e-4"
        if not self.bias_min <= b <= self.bias_max:
            return f"bias {b}e-4 rad outside this robot's [{self.bias_min}, {self.bias_max}]e-4 rad"
        if not self.period_min <= p <= self.period_max:
            return f"period {p}e-3 s outside this robot's [{self.period_min}, {self.period_max}]e-3 s"
        if b - amp < self.servo_min - 1 or b + amp > self.servo_max + 1:
            return (f"fin sweep [{b - amp}, {b + amp}]e-4 rad leaves the servo range "
                    f"[{self.servo_min}, {self.servo_max}]e-4 rad")  # fmt: skip
        return None


def check_robot_limits(cmd: Command, robot: RobotParams) -> None:
    """Raise ``ValueError`` unless ``cmd`` respects ``robot``'s amplitude, zeta, bias, period
    and servo limits (as the robot checks them once ``cmd`` is on the wire)."""
    if cmd.stop:
        return
    for name in ("amp_right", "amp_left"):
        beat = FinBeat(cmd.bias, getattr(cmd, name), cmd.period, cmd.zeta)
        robot.check_beat(beat, f"Command.{name}")
    reason = RobotLimits.from_robot(robot).refusal(cmd)
    if reason is not None:
        raise ValueError(f"Command: {reason} ({robot.source})")


def accept_on_robot(cmd: Command, robot: RobotParams) -> Command:
    """The command a robot with ``robot``'s limits runs for a received ``cmd`` (robot side).

    The robot decides in wire counts (:meth:`RobotLimits.refusal`, the firmware's rule); a
    command it obeys may lie a hair beyond a limit because of the wire rounding (``zeta_min =
    1/3.5`` travels as 0.2857): such values are set to the limit here, so the returned command
    passes ``robot.check_beat``. A refused command raises ``ValueError``; the caller drops it.
    """
    if cmd.stop:
        return cmd
    reason = RobotLimits.from_robot(robot).refusal(cmd)
    if reason is not None:
        raise ValueError(f"robot refuses {cmd!r}: {reason}")

    def amp(a: float) -> float:
        a = min(a, robot.amplitude_max)
        over = max(cmd.bias + a - robot.servo_max, robot.servo_min - (cmd.bias - a))
        return max(0.0, a - over) if over > 0 else a

    zeta = min(max(cmd.zeta, robot.zeta_min), robot.zeta_max)
    out = Command(seq=cmd.seq, amp_right=amp(cmd.amp_right), amp_left=amp(cmd.amp_left), zeta=zeta,
                  bias=cmd.bias, period=cmd.period, epoch=cmd.epoch)  # fmt: skip
    for name in ("amp_right", "amp_left"):
        robot.check_beat(FinBeat(out.bias, getattr(out, name), out.period, out.zeta), f"Command.{name}")
    return out


def _counts(cmd: Command) -> tuple[int, int, int, int, int]:
    if cmd.stop:
        return (0, 0, 0, 0, 0)
    return (
        _round_count(cmd.amp_right, AMPLITUDE_UNIT),
        _round_count(cmd.amp_left, AMPLITUDE_UNIT),
        _round_count(cmd.zeta, ZETA_UNIT),
        _round_count(cmd.bias, BIAS_UNIT),
        _round_count(cmd.period, PERIOD_UNIT),
    )


def _payload(cmd: Command) -> bytes:
    if cmd.stop:
        return b""
    return b"".join(c.to_bytes(2, "big") for c in _counts(cmd))


def command_from_counts(seq: int, mtype: int, counts, epoch: int = 0) -> Command:
    """A :class:`Command` from wire counts ``(amp_right, amp_left, zeta, bias, period)``.

    Raises ``ValueError`` when the values are outside the protocol bounds.
    """
    if mtype == TYPE_STOP:
        return Command(seq=seq, stop=True, epoch=epoch)
    a_r, a_l, z, b, p = counts
    # rounding the products keeps quantise(decode(x)) == x bit for bit
    return Command(
        seq=seq,
        amp_right=round(a_r * AMPLITUDE_UNIT, 10),
        amp_left=round(a_l * AMPLITUDE_UNIT, 10),
        zeta=round(z * ZETA_UNIT, 10),
        bias=round(b * BIAS_UNIT, 10),
        period=round(p * PERIOD_UNIT, 10),
        epoch=epoch,
    )


def _decode_payload(seq: int, mtype: int, payload: bytes, epoch: int = 0) -> Command:
    """Build a Command from a payload; raises ValueError when the values are out of range."""
    counts = None
    if mtype == TYPE_COMMAND:
        counts = [int.from_bytes(payload[k : k + 2], "big") for k in range(0, 10, 2)]
    return command_from_counts(seq, mtype, counts, epoch)


def _checked(cmd: Command, robot: RobotParams | None) -> None:
    if not isinstance(cmd, Command):
        raise TypeError(f"encode_command needs a Command, got {type(cmd).__name__}")
    _validate(cmd)
    if robot is not None:
        check_robot_limits(cmd, robot)
    try:  # what the receiver will decode must pass its checks too (rounding at a bound)
        received = cmd.quantised()
        if robot is not None:
            accept_on_robot(received, robot)
    except ValueError as exc:
        raise ValueError(f"{cmd!r} leaves the allowed range once rounded to the wire units: {exc}") from None


def _wire(raw: bytes) -> bytes:
    return b"\x00" + cobs_encode(raw) + b"\x00"


def _seal(header: bytes, payload: bytes, key: bytes | None) -> bytes:
    """The wire frame of ``header + payload``: with a key, the type's authenticated bit set and
    the MAC appended; then the CRC; COBS and the delimiters."""
    if key is not None:
        header = header[:1] + bytes((header[1] | TYPE_AUTH,)) + header[2:]
        raw = header + payload
        raw += frame_mac(key, raw)
    else:
        raw = header + payload
    return _wire(raw + crc16_ccitt_false(raw).to_bytes(2, "big"))


def encode_command(cmd: Command, robot: RobotParams | None = None, key: bytes | None = None) -> bytes:
    """The protocol-v2 wire frame of ``cmd``: ``0x00, COBS(raw), 0x00`` (module docstring).

    Parameters
    ----------
    cmd : Command
        Amplitudes and bias in rad, period in s (eq. 9).
    robot : RobotParams, optional
        When given, also refuse commands beyond this robot's limits (amplitude_max, zeta
        bounds, the fixed bias and period, servo range).
    key : bytes, optional
        The :data:`KEY_LEN`-byte link key: an authenticated frame (type bit :data:`TYPE_AUTH`,
        MAC :func:`frame_mac` over header and payload, 8 bytes longer).

    Raises
    ------
    ValueError
        On a non-finite or out-of-range value (checked again here, whatever built ``cmd``), or a
        key that is not :data:`KEY_LEN` bytes.
    """
    _checked(cmd, robot)
    key = _check_key(key)
    mtype = TYPE_STOP if cmd.stop else TYPE_COMMAND
    header = bytes((VERSION, mtype)) + cmd.epoch.to_bytes(4, "big") + cmd.seq.to_bytes(2, "big")
    return _seal(header, _payload(cmd), key)


def encode_command_v1(cmd: Command) -> bytes:
    """The protocol-v1 frame of ``cmd`` (no stuffing, no epoch): for tests and old captures."""
    _checked(cmd, None)
    mtype = TYPE_STOP if cmd.stop else TYPE_COMMAND
    payload = _payload(cmd)
    body = bytes((len(payload), VERSION_1, mtype)) + cmd.seq.to_bytes(2, "big") + payload
    return bytes((START,)) + body + crc16_ccitt_false(body).to_bytes(2, "big")


@dataclass(frozen=True)
class Status:
    """A robot-to-host status frame (protocol v2, type ``0x81``; module docstring).

    Attributes
    ----------
    epoch : int
        The session epoch the robot follows (0 before any host).
    seq : int
        The robot's status-frame counter (uint16).
    last_seq : int
        Last host sequence number taken in order.
    fin_state : int
        Index into :data:`FIN_STATES` (neutral, beating, stopped, watchdog).
    watchdog : int
        Index into :data:`WATCHDOG_STATES` (disarmed, armed, tripped).
    flags : int
        Bit 0 session known, bit 1 / 2 right / left servo rate-limited.
    watchdog_left : float
        s until the watchdog trips (0 unless armed), ms resolution.
    supply_voltage : float or None
        V (mV resolution); None when the robot does not measure it (wire ``0xFFFF``).
    uptime : float
        s since the robot started (ms resolution).
    accepted, bad_frames, rejected, stale, lost : int
        Counters, low 16 bits (see the module docstring).
    auth_failures : int
        Frames the robot dropped for their MAC (wrong, missing, or one it has no key for), low
        16 bits.
    fingerprint : int
        The robot's limits fingerprint (:attr:`RobotLimits.fingerprint` of the limits its
        firmware was built with), uint32.
    authenticated : bool
        The frame carried a valid MAC (set by the decoder; not on the wire as a field).
    """

    epoch: int
    seq: int
    last_seq: int
    fin_state: int
    watchdog: int
    flags: int
    watchdog_left: float
    supply_voltage: float | None
    uptime: float
    accepted: int
    bad_frames: int
    rejected: int
    stale: int
    lost: int
    auth_failures: int = 0
    fingerprint: int = 0
    authenticated: bool = False

    @property
    def fin_state_name(self) -> str:
        """``"neutral"``, ``"beating"``, ``"stopped"`` or ``"watchdog"`` (``"unknown"`` else)."""
        return FIN_STATES[self.fin_state] if self.fin_state < len(FIN_STATES) else "unknown"

    @property
    def watchdog_name(self) -> str:
        """``"disarmed"``, ``"armed"`` or ``"tripped"`` (``"unknown"`` else)."""
        return WATCHDOG_STATES[self.watchdog] if self.watchdog < len(WATCHDOG_STATES) else "unknown"

    @property
    def session(self) -> bool:
        """True once the robot follows a host session."""
        return bool(self.flags & 1)

    def as_row(self) -> dict:
        """The fields as a flat dict (SI units; supply NaN when absent), e.g. for a log."""
        row = {name: getattr(self, name) for name in _STATUS_FIELDS}
        row["supply_voltage"] = math.nan if self.supply_voltage is None else self.supply_voltage
        row["authenticated"] = int(self.authenticated)
        return row


_STATUS_FIELDS = (
    "epoch", "seq", "last_seq", "fin_state", "watchdog", "flags", "watchdog_left", "supply_voltage",
    "uptime", "accepted", "bad_frames", "rejected", "stale", "lost", "auth_failures", "fingerprint",
    "authenticated",
)  # fmt: skip


def encode_status(status: Status, key: bytes | None = None) -> bytes:
    """The wire frame of a status (what the robot sends; used by the Python firmware model); with
    the link ``key`` an authenticated one (``status.authenticated`` is not on the wire)."""
    supply = 0xFFFF if status.supply_voltage is None else round(status.supply_voltage * 1000)
    fields = [
        (status.last_seq, 2), (status.fin_state, 1), (status.watchdog, 1), (status.flags, 1),
        (round(status.watchdog_left * 1000), 2), (supply, 2), (round(status.uptime * 1000), 4),
        (status.accepted, 2), (status.bad_frames, 2), (status.rejected, 2), (status.stale, 2),
        (status.lost, 2), (status.auth_failures, 2), (status.fingerprint, 4),
    ]  # fmt: skip
    payload = b"".join((value & ((1 << (8 * size)) - 1)).to_bytes(size, "big") for value, size in fields)
    header = bytes((VERSION, TYPE_STATUS)) + status.epoch.to_bytes(4, "big") + status.seq.to_bytes(2, "big")
    return _seal(header, payload, _check_key(key))


def _decode_status(raw: bytes, authenticated: bool) -> Status:
    p = raw[_HEADER:]

    def u16(k):
        return int.from_bytes(p[k : k + 2], "big")

    supply = u16(7)
    return Status(
        epoch=int.from_bytes(raw[2:6], "big"), seq=int.from_bytes(raw[6:8], "big"), last_seq=u16(0),
        fin_state=p[2], watchdog=p[3], flags=p[4], watchdog_left=u16(5) / 1000,
        supply_voltage=None if supply == 0xFFFF else supply / 1000,
        uptime=int.from_bytes(p[9:13], "big") / 1000,
        accepted=u16(13), bad_frames=u16(15), rejected=u16(17), stale=u16(19), lost=u16(21),
        auth_failures=u16(23), fingerprint=int.from_bytes(p[25:29], "big"), authenticated=authenticated,
    )  # fmt: skip


@dataclass(frozen=True)
class LimitsReport:
    """A robot-to-host limits frame (type ``0x82``): the limits the robot's firmware enforces.

    The robot sends it after every :data:`LIMITS_EVERY`-th status frame (1 Hz) and after the
    status frame that answers a new session, so that a host whose robot file differs can say
    which limit does (:meth:`RobotLimits.differences`).

    Attributes
    ----------
    epoch : int, the session epoch the robot follows.  seq : int, the status counter it goes with.
    limits : RobotLimits, in wire counts.  authenticated : bool, it carried a valid MAC.
    """

    epoch: int
    seq: int
    limits: RobotLimits
    authenticated: bool = False


def encode_limits(limits: RobotLimits, epoch: int = 0, seq: int = 0, key: bytes | None = None) -> bytes:
    """The wire frame of a limits report (what the robot sends after some status frames)."""
    header = bytes((VERSION, TYPE_LIMITS)) + epoch.to_bytes(4, "big") + seq.to_bytes(2, "big")
    return _seal(header, limits.payload(), _check_key(key))


@dataclass
class DecoderStats:
    """Counters of a :class:`FrameDecoder` (all since construction).

    Attributes
    ----------
    bytes_in : bytes fed.
    frames : command and stop frames accepted (returned).
    statuses : status frames decoded (robot -> host).
    crc_errors : candidate frames with a plausible layout and a wrong CRC.
    malformed : v2: delimited runs that are no frame (bad COBS, wrong length, version or type,
        longer than :data:`MAX_ENCODED_FRAME`).
    false_starts : v1: start bytes whose header (length, version, type) was impossible.
    invalid : frames with a valid CRC but out-of-range values (dropped).
    lost : sequence numbers skipped between accepted frames of one epoch.
    duplicates : accepted frames repeating the previous sequence number.
    out_of_order : accepted frames whose sequence number went backwards within an epoch.
    sessions : epochs seen (a new epoch is a new host session: its numbering starts afresh).
    discarded_bytes : bytes dropped (v2: of the frames dropped; v1: while searching a start byte).
    bad_mac : authenticated frames whose MAC is wrong (a decoder with a key).
    missing_mac : frames without a MAC at a decoder with a key (refused: the authenticated mode).
    unkeyed_mac : authenticated frames at a decoder without a key (nothing to check them with).
    limits : limits frames decoded (robot -> host).
    """

    bytes_in: int = 0
    frames: int = 0
    statuses: int = 0
    crc_errors: int = 0
    malformed: int = 0
    false_starts: int = 0
    invalid: int = 0
    lost: int = 0
    duplicates: int = 0
    out_of_order: int = 0
    sessions: int = 0
    discarded_bytes: int = 0
    bad_mac: int = 0
    missing_mac: int = 0
    unkeyed_mac: int = 0
    limits: int = 0

    @property
    def auth_failures(self) -> int:
        """Frames dropped for their MAC: ``bad_mac + missing_mac + unkeyed_mac``."""
        return self.bad_mac + self.missing_mac + self.unkeyed_mac


class FrameDecoder:
    """Stream decoder of link frames: ``feed(chunk) -> list[Command]``, never raises on data.

    Parameters
    ----------
    version : {2, 1}
        2 (default): COBS frames between zero delimiters (module docstring); the bytes between
        two zeros are one candidate frame, checked for COBS, version, type, length, CRC and
        values; anything else is counted and dropped. 1: the legacy unstuffed frames (for old
        captures), searched by start byte.
    statuses : bool
        v2: decode the robot's status and limits frames (host side, default; runs of up to
        :data:`MAX_ENCODED_STATUS` bytes). False: they are malformed, as for the robot's own
        decoder (the firmware accepts host frames only; runs of up to :data:`MAX_ENCODED_FRAME`).
    key : bytes, optional
        v2: the link key (:data:`KEY_LEN` bytes): the authenticated mode. Only frames with a
        valid MAC (:func:`frame_mac`, checked with :func:`hmac.compare_digest`) decode; frames
        without one are counted ``missing_mac``, a wrong one ``bad_mac``. Without a key,
        authenticated frames are counted ``unkeyed_mac`` and dropped.

    Bytes may arrive in any chunking; at most one incomplete frame is kept between calls.
    Status frames are not returned by :meth:`feed`; they are in :attr:`statuses` (the latest
    :attr:`last_status`), or returned along with the commands by :meth:`feed_frames`; the latest
    limits frame is :attr:`last_limits`.
    """

    def __init__(self, version: int = VERSION, statuses: bool = True, key: bytes | None = None):
        if version not in (VERSION, VERSION_1):
            raise ValueError(f"FrameDecoder: version = {version!r} must be 2 or 1")
        self.version = version
        self.accept_statuses = bool(statuses)
        self.key = _check_key(key)
        if self.key is not None and version != VERSION:
            raise ValueError("FrameDecoder: the authenticated mode is protocol version 2")
        self._max_run = MAX_ENCODED_STATUS if self.accept_statuses else MAX_ENCODED_FRAME
        self.stats = DecoderStats()
        #: Status frames decoded and not yet taken (:meth:`take_statuses`), oldest first.
        self.statuses: list[Status] = []
        self.last_status: Status | None = None
        #: The latest limits frame (robot -> host), None before one.
        self.last_limits: LimitsReport | None = None
        self._buf = bytearray()
        self._overflow = False
        self._last: tuple[int, int] | None = None  # (epoch, seq) of the last accepted frame

    def __repr__(self) -> str:
        return f"FrameDecoder(version={self.version}, stats={self.stats})"

    @property
    def crc_errors(self) -> int:
        """Candidate frames rejected by the CRC."""
        return self.stats.crc_errors

    @property
    def lost(self) -> int:
        """Sequence numbers missing between accepted frames."""
        return self.stats.lost

    def take_statuses(self) -> list[Status]:
        """The status frames decoded since the last call, oldest first."""
        out, self.statuses = self.statuses, []
        return out

    def feed(self, chunk: bytes | bytearray | memoryview) -> list[Command]:
        """Add received bytes; return the commands (and stops) completed by them, in order.

        Raises ``TypeError`` only when ``chunk`` is not bytes-like (a programming error); any
        byte content is accepted.
        """
        return [f for f in self.feed_frames(chunk) if isinstance(f, Command)]

    def feed_frames(self, chunk: bytes | bytearray | memoryview) -> list[Command | Status | LimitsReport]:
        """As :meth:`feed`, with the status and limits frames in stream order among the commands."""
        if not isinstance(chunk, bytes | bytearray | memoryview):
            raise TypeError(f"feed needs bytes, got {type(chunk).__name__}")
        data = bytes(chunk)
        self.stats.bytes_in += len(data)
        if self.version == VERSION_1:
            return self._feed_v1(data)
        out: list[Command | Status] = []
        start = 0
        while True:
            z = data.find(0, start)
            self._append(data[start:] if z < 0 else data[start:z])
            if z < 0:
                break
            self._end_frame(out)
            start = z + 1
        return out

    # --- version 2 ----------------------------------------------------------------------
    def _append(self, seg: bytes) -> None:
        room = self._max_run - len(self._buf)
        if len(seg) > room:
            self._buf += seg[:room]
            self._overflow = True
            self.stats.discarded_bytes += len(seg) - room
        else:
            self._buf += seg

    def _end_frame(self, out: list) -> None:
        buf, st = self._buf, self.stats
        if not buf and not self._overflow:
            return  # an empty frame: a leading delimiter, an idle line
        frame = None if self._overflow else self._decode(bytes(buf))
        if self._overflow:
            st.malformed += 1
        if frame is None:
            st.discarded_bytes += len(buf)
        else:
            out.append(frame)
        self._buf = bytearray()
        self._overflow = False

    def _decode(self, encoded: bytes) -> Command | Status | LimitsReport | None:
        st = self.stats
        raw = cobs_decode(encoded)
        if raw is None or len(raw) < _HEADER + _CRC:
            st.malformed += 1
            return None
        version, mtype = raw[0], raw[1]
        auth = bool(mtype & TYPE_AUTH)
        mtype &= ~TYPE_AUTH
        if (version != VERSION or _RAW_LENGTH.get(raw[1]) != len(raw)
                or (mtype not in _HOST_TYPES and not self.accept_statuses)):  # fmt: skip
            st.malformed += 1
            return None
        if binascii.crc_hqx(raw[:-2], 0xFFFF) != int.from_bytes(raw[-2:], "big"):
            st.crc_errors += 1
            return None
        end = len(raw) - _CRC
        if self.key is not None:
            if not auth:
                st.missing_mac += 1
                return None
            end -= MAC_LEN
            if not hmac.compare_digest(frame_mac(self.key, raw[:end]), raw[end:-_CRC]):
                st.bad_mac += 1
                return None
        elif auth:
            st.unkeyed_mac += 1
            return None
        if mtype == TYPE_STATUS:
            status = _decode_status(raw, auth)
            st.statuses += 1
            self.statuses.append(status)
            del self.statuses[:-256]  # bounded: a host that never takes them keeps the last 256
            self.last_status = status
            return status
        epoch = int.from_bytes(raw[2:6], "big")
        seq = int.from_bytes(raw[6:8], "big")
        if mtype == TYPE_LIMITS:
            report = LimitsReport(epoch, seq, RobotLimits.from_payload(raw[_HEADER:end]), auth)
            st.limits += 1
            self.last_limits = report
            return report
        try:
            cmd = _decode_payload(seq, mtype, raw[_HEADER:end], epoch)
        except ValueError:
            st.invalid += 1
            return None
        self._count_seq(epoch, seq)
        st.frames += 1
        return cmd

    def _count_seq(self, epoch: int, seq: int) -> None:
        last = self._last
        if last is None or last[0] != epoch:
            self.stats.sessions += 1  # a new session numbers afresh: nothing lost
        else:
            d = (seq - last[1]) & 0xFFFF
            if d == 0:
                self.stats.duplicates += 1
            elif d < 0x8000:
                self.stats.lost += d - 1
            else:
                self.stats.out_of_order += 1
        self._last = (epoch, seq)

    # --- version 1 (legacy) -------------------------------------------------------------
    def _feed_v1(self, chunk: bytes) -> list[Command | Status]:
        st = self.stats
        buf = self._buf
        buf += chunk
        out: list[Command | Status] = []
        n = len(buf)
        i = 0
        while True:
            j = buf.find(START, i)
            if j < 0:
                st.discarded_bytes += n - i
                i = n
                break
            st.discarded_bytes += j - i
            if n - j < 4:  # header not complete yet: check what is there
                if n - j >= 2 and buf[j + 1] not in _V1_LENGTHS:
                    st.false_starts += 1
                    i = j + 1
                    continue
                if n - j >= 3 and buf[j + 2] != VERSION_1:
                    st.false_starts += 1
                    i = j + 1
                    continue
                k = _v1_complete_frame_after(buf, j + 1, n)
                if k >= 0:  # a whole valid frame follows: j was a false start
                    st.false_starts += 1
                    i = k
                    continue
                i = j
                break
            length, version, mtype = buf[j + 1], buf[j + 2], buf[j + 3]
            if version != VERSION_1 or _V1_PAYLOAD.get(mtype) != length:
                st.false_starts += 1
                i = j + 1
                continue
            total = _V1_HEADER + length + _CRC
            if n - j < total:
                # Incomplete. Do not let a false start hold back a complete frame behind it
                # (e.g. the final stop command): look for one in the bytes already here.
                k = _v1_complete_frame_after(buf, j + 1, n)
                if k >= 0:
                    st.false_starts += 1
                    i = k
                    continue
                i = j
                break
            end = j + total
            crc = (buf[end - 2] << 8) | buf[end - 1]
            if binascii.crc_hqx(buf[j + 1 : end - 2], 0xFFFF) != crc:
                st.crc_errors += 1
                i = j + 1
                continue
            seq = (buf[j + 4] << 8) | buf[j + 5]
            try:
                cmd = _decode_payload(seq, mtype, bytes(buf[j + _V1_HEADER : end - 2]))
            except ValueError:
                st.invalid += 1
                i = end
                continue
            self._count_seq(0, seq)
            st.frames += 1
            out.append(cmd)
            i = end
        del buf[:i]
        return out


_V1_PAYLOAD = {TYPE_COMMAND: 10, TYPE_STOP: 0}
_V1_LENGTHS = frozenset(_V1_PAYLOAD.values())
_V1_HEADER = 6  # start, length, version, type, seq (2)
_V1_STOP_SIZE = _V1_HEADER + _CRC


def _v1_complete_frame_after(buf: bytearray, start: int, n: int) -> int:
    """Offset of the first complete, CRC-valid v1 frame starting in ``buf[start:n]``, or -1."""
    k = buf.find(START, start)
    while 0 <= k <= n - _V1_STOP_SIZE:
        length = buf[k + 1]
        if buf[k + 2] == VERSION_1 and _V1_PAYLOAD.get(buf[k + 3]) == length:
            end = k + _V1_HEADER + length + _CRC
            if end <= n:
                crc = (buf[end - 2] << 8) | buf[end - 1]
                if binascii.crc_hqx(buf[k + 1 : end - 2], 0xFFFF) == crc:
                    return k
        k = buf.find(START, k + 1)
    return -1


try:  # pyserial's flush() calls termios.tcdrain, which raises termios.error (not an OSError)
    import termios

    _OS_ERRORS: tuple = (OSError, termios.error)
except ImportError:  # pragma: no cover - Windows
    _OS_ERRORS = (OSError,)


class LinkError(ConnectionError):
    """The serial link cannot be opened or has gone down (message names the port)."""


class RobotCheckError(LinkError):
    """The robot at the other end of the link is not one to command (:meth:`RobotLink.handshake`):
    silent, following another epoch, built with other limits than the host's robot file, or in
    the other authentication mode. The message says which, and is a session's stop reason."""


@dataclass(frozen=True)
class SessionStart:
    """What :meth:`RobotLink.handshake` found: the robot's first status frame echoing this
    link's epoch (its counters are the session's baseline), the latest limits frame (None when
    none came), the epoch, and every status frame read meanwhile (oldest first)."""

    status: Status
    limits: LimitsReport | None
    epoch: int
    received: tuple = ()


def _ahead(a: int, b: int) -> bool:
    """Epoch ``a`` is ahead of ``b`` in serial-number arithmetic (RFC 1982): ``0 < (a - b) mod
    2^32 < 2^31``."""
    return 0 < (a - b) & 0xFFFFFFFF < 0x80000000


def _time_epoch() -> int:
    """An epoch from the wall clock (s since 1970, uint32): later sessions take larger epochs,
    whatever the robot remembers (the authenticated mode's rule)."""
    return int(time.time()) & 0xFFFFFFFF or 1


def _counter_rise(now: int, before: int) -> int:
    """How much a 16-bit counter of the status frame rose (0 when it did not or went back)."""
    d = (now - before) & 0xFFFF
    return d if d < 0x8000 else 0


#: Open links, closed (with a stop command) at interpreter exit.
_OPEN_LINKS: weakref.WeakSet = weakref.WeakSet()


@atexit.register
def _close_open_links() -> None:
    for link in list(_OPEN_LINKS):
        link.close()


class RobotLink:
    """The host end of the radio link, over pyserial's ``serial_for_url``.

    Parameters
    ----------
    url : str
        A device path (``/dev/ttyUSB0``, the emulator's pseudo-terminal), ``socket://host:port``
        or ``loop://`` (what is written is read back).
    baudrate : int
        The XBee's serial rate (factory default 9600 baud; irrelevant for a pty or socket).
    robot : RobotParams, optional
        Refuse commands beyond this robot's limits before they are sent (default: the paper's
        robot).
    write_timeout : float
        Seconds a write may block before the link is declared down.
    epoch : int, optional
        Session epoch of the frames sent (protocol v2); default a random non-zero uint32, new
        for every link, so that a robot tells this session's frames from an earlier one's. With
        a key: the wall clock's seconds (an authenticated robot takes only epochs ahead of its
        current one; :meth:`handshake` moves it past the robot's if needed).
    key : bytes, optional
        The :data:`KEY_LEN`-byte link key: every frame sent carries a MAC, and only robot
        frames with a valid MAC are read (the authenticated mode; ``firmware/PROTOCOL.md``).

    A device path is opened exclusively (POSIX): while one link holds the port, another one, in
    this process or another, raises :class:`LinkError` naming the port. :meth:`handshake`
    starts a session: it checks that the robot listens, has this host's limits and speaks the
    same authentication mode, before any fin command is sent.

    A stop command is sent by :meth:`close`, which runs on leaving a ``with`` block (also on
    an exception or KeyboardInterrupt) and, for links still open, at interpreter exit
    (``atexit``). This is best effort: a SIGKILL or a power cut sends nothing, hence the
    robot's own watchdog.
    """

    def __init__(self, url: str, baudrate: int = 9600, robot: RobotParams | None = None,
                 write_timeout: float = 1.0, epoch: int | None = None, key: bytes | None = None):  # fmt: skip
        import serial

        self.url = url
        self.robot = robot if robot is not None else _PAPER_ROBOT
        try:
            self.key = _check_key(key)
        except ValueError as exc:
            raise ValueError(f"RobotLink: {exc}") from None
        if epoch is None:
            epoch = _time_epoch() if self.key is not None else (secrets.randbits(32) or 1)
        self.epoch = epoch
        if not (isinstance(self.epoch, int) and not isinstance(self.epoch, bool) and 0 <= self.epoch < 2**32):
            raise ValueError(f"RobotLink: epoch = {epoch!r} must be an integer in [0, 2**32 - 1]")
        self.decoder = FrameDecoder(key=self.key)
        self._seq = 0
        self._serial_exc = serial.SerialException
        # One host per robot: a device (or pseudo-terminal) is opened exclusively (pyserial's
        # flock on POSIX); a second RobotLink, in this process or another, is refused.
        exclusive = os.name == "posix" and "://" not in url
        try:
            self._port = serial.serial_for_url(url, baudrate=baudrate, timeout=0,
                                               write_timeout=write_timeout,
                                               **({"exclusive": True} if exclusive else {}))  # fmt: skip
        except (serial.SerialException, OSError, ValueError) as exc:
            if exclusive and "exclusively lock" in str(exc):
                raise LinkError(f"cannot open the robot link {url!r}: the port is in use by another "
                                "session or program (one host per robot)") from exc  # fmt: skip
            raise LinkError(f"cannot open the robot link {url!r}: {exc}") from exc
        _OPEN_LINKS.add(self)

    @property
    def closed(self) -> bool:
        """True once the port is closed."""
        return not self._port.is_open

    @property
    def authenticated(self) -> bool:
        """True when frames carry a MAC (a key was given)."""
        return self.key is not None

    @property
    def next_seq(self) -> int:
        """The sequence number of the next frame this link sends (frames sent so far, mod 2^16)."""
        return self._seq

    def _next_seq(self) -> int:
        seq = self._seq
        self._seq = (self._seq + 1) & 0xFFFF
        return seq

    def send(self, cmd: Command) -> bytes:
        """Encode ``cmd`` (checked against the robot's limits) and write it; returns the frame.

        Raises ``ValueError`` for a bad command (nothing is written) and :class:`LinkError` when
        the port is closed or the write fails.
        """
        frame = encode_command(cmd, self.robot, self.key)
        if self.closed:
            raise LinkError(f"robot link {self.url!r} is closed")
        try:
            written = self._port.write(frame)
            self._port.flush()
        except (self._serial_exc, *_OS_ERRORS) as exc:
            raise LinkError(f"robot link {self.url!r} is down: {exc}") from exc
        if written is not None and written != len(frame):
            raise LinkError(f"robot link {self.url!r}: wrote {written} of {len(frame)} bytes")
        return frame

    def send_fins(self, amp_right: float, amp_left: float, zeta: float,
                  bias: float | None = None, period: float | None = None) -> Command:  # fmt: skip
        """Send a fin command with the next sequence number (rad, s); returns it.

        ``bias`` and ``period`` default to the robot's fixed ``gamma_0`` and ``T_p``.
        """
        cmd = Command(
            seq=self._seq,
            amp_right=amp_right,
            amp_left=amp_left,
            zeta=zeta,
            bias=self.robot.gamma0 if bias is None else bias,
            period=self.robot.period if period is None else period,
            epoch=self.epoch,
        )
        self.send(cmd)
        self._next_seq()
        return cmd

    def stop(self) -> Command:
        """Send a stop command (fins to neutral) with the next sequence number."""
        cmd = stop_command(self._seq, self.epoch)
        self.send(cmd)
        self._next_seq()
        return cmd

    @property
    def last_status(self) -> Status | None:
        """The robot's latest status frame (None before the first)."""
        return self.decoder.last_status

    def poll_status(self) -> list[Status]:
        """Read what has arrived; return the robot's status frames received since the last call
        (oldest first). Never blocks; raises :class:`LinkError` when the port is down."""
        self.read()
        return self.decoder.take_statuses()

    # --- the start of a session ----------------------------------------------------------
    def handshake(self, timeout: float = 1.0, wait=None) -> SessionStart:
        """Start a session: make sure the robot listens to this link and may be commanded.

        1. With a key: wait for a status frame with a valid MAC and take an epoch ahead of the
           one the robot follows (an authenticated robot refuses earlier ones).
        2. Send a stop frame (fins to neutral): the robot adopts this link's epoch and answers
           at once with a status frame (and its limits frame).
        3. Wait for a status frame that echoes the epoch, and compare its limits fingerprint
           with :class:`RobotLimits` of this link's robot file; when they differ, wait for the
           robot's limits frame to name the limits that differ.

        Parameters
        ----------
        timeout : float
            s of wall time to wait at each step (a status frame comes every 0.25 s).
        wait : callable, optional
            ``wait(seconds)`` between reads (default ``time.sleep``); a simulated robot passes
            one that lets it run (:class:`fishlab.hardware.live.Session`).

        Returns
        -------
        SessionStart

        Raises
        ------
        RobotCheckError
            The robot is silent, follows another epoch, has other limits than the robot file,
            or speaks the other authentication mode; the message says which.
        LinkError
            The port is down.
        """
        wait = time.sleep if wait is None else wait
        seen: list[Status] = []
        if self.key is not None:
            first = self._await(lambda st: seen.append(st) or True, timeout, wait)
            if first is None:
                raise RobotCheckError(self._silence("before the session's first frame", timeout))
            if first.session and not _ahead(self.epoch, first.epoch):
                self.epoch = (first.epoch + 1) & 0xFFFFFFFF or 1  # ahead of the robot's
        self.stop()
        start = self._await(lambda st: seen.append(st) or st.epoch == self.epoch, timeout, wait)
        if start is None:
            if seen:
                last = seen[-1]
                raise RobotCheckError(
                    f"robot not listening: its status frames follow epoch {last.epoch:#010x}, not this "
                    f"session's {self.epoch:#010x}{self._mode_hint(last)}")  # fmt: skip
            raise RobotCheckError(self._silence("of the session's first frame", timeout))
        own = RobotLimits.from_robot(self.robot)
        report = self.decoder.last_limits
        if start.fingerprint != own.fingerprint:
            deadline = time.monotonic() + max(timeout, LIMITS_EVERY * STATUS_PERIOD + 0.25)
            while not (report is not None and report.epoch == self.epoch) and time.monotonic() < deadline:
                wait(0.02)
                self.read()
                report = self.decoder.last_limits
            what = f"limits fingerprint {start.fingerprint:#010x} on the robot, {own.fingerprint:#010x} here"
            if (report is not None and report.epoch == self.epoch
                    and report.limits.fingerprint == start.fingerprint):  # fmt: skip
                what = "; ".join(own.differences(report.limits)[:6]) or what
            raise RobotCheckError(
                f"robot limits differ: its firmware was built from other limits than {self.robot.source}: "
                f"{what}; no command sent (rebuild the firmware from this file, or give the session the "
                "robot's file)")  # fmt: skip
        seen += self.poll_status()  # (the limits frame came with statuses, if any)
        return SessionStart(start, report if report is not None and report.epoch == self.epoch else None,
                            self.epoch, tuple(seen))  # fmt: skip

    def _await(self, want, timeout: float, wait) -> Status | None:
        """The first status frame received for which ``want(status)`` holds, within ``timeout``
        s of wall time (None when none)."""
        deadline = time.monotonic() + timeout
        while True:
            statuses = self.poll_status()
            for k, status in enumerate(statuses):
                if want(status):
                    self.decoder.statuses[:0] = statuses[k + 1 :]  # the later ones stay to be taken
                    return status
            if time.monotonic() >= deadline:
                return None
            wait(0.02)

    def _mode_problem(self) -> str | None:
        """The stop reason when the robot's frames are of the other authentication mode (what
        this link's decoder dropped), else None."""
        st = self.decoder.stats
        if self.key is None and st.unkeyed_mac:
            return (f"robot authenticated, this host is not: {st.unkeyed_mac} of its frames carry a MAC "
                    "(its firmware has a link key) and no key is configured here: set "
                    "FISHLAB_LINK_KEY_FILE or [link] key_file in data/live.toml")  # fmt: skip
        if self.key is not None and st.bad_mac:
            return (f"robot authentication failed: {st.bad_mac} of its frames failed the MAC check "
                    "(its firmware was built with another link key than this host's)")  # fmt: skip
        if self.key is not None and st.missing_mac:
            return (f"robot unauthenticated: {st.missing_mac} of its frames carry no MAC; a link key "
                    "is configured here, so the session refuses an unauthenticated robot")  # fmt: skip
        return None

    def _mode_hint(self, status: Status) -> str:
        problem = self._mode_problem()
        if problem is not None:
            return f" ({problem})"
        if status.auth_failures:
            return f" (the robot counts {status.auth_failures} frames failing authentication)"
        return ""

    def _silence(self, when: str, timeout: float) -> str:
        problem = self._mode_problem()
        if problem is not None:
            return problem
        st = self.decoder.stats
        return (f"robot silent: no status frame within {timeout:g} s {when} ({st.bytes_in} bytes "
                f"received, {st.crc_errors} with a bad CRC, {st.malformed} malformed)")  # fmt: skip

    def read(self) -> list[Command]:
        """Decode whatever bytes have arrived (e.g. a ``loop://`` echo); never blocks. Status
        frames go to :attr:`last_status` and :meth:`poll_status`."""
        if self.closed:
            raise LinkError(f"robot link {self.url!r} is closed")
        try:
            waiting = self._port.in_waiting
            data = self._port.read(waiting) if waiting else b""
        except (self._serial_exc, *_OS_ERRORS) as exc:
            raise LinkError(f"robot link {self.url!r} is down: {exc}") from exc
        return self.decoder.feed(data)

    def close(self) -> None:
        """Send a stop command (best effort: errors are swallowed) and close the port.

        Idempotent; safe to call on a link that is already down.
        """
        if self.closed:
            return
        try:
            self.stop()
        except (LinkError, ValueError):
            pass
        try:
            self._port.close()
        except (self._serial_exc, *_OS_ERRORS):
            pass
        _OPEN_LINKS.discard(self)

    def __enter__(self) -> RobotLink:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"RobotLink({self.url!r}, epoch={self.epoch:#010x}, {'closed' if self.closed else 'open'})"


class StatusMonitor:
    """What a session reads in the robot's status frames after :meth:`RobotLink.handshake`.

    Each status frame is checked (:meth:`check`) and every frame sent is recorded
    (:meth:`sent`) until a status frame shows the robot took it; a reason to stop comes back
    (a string, the session's stop reason) when

    * the status carries another epoch than this session's: another transmitter took the robot
      (or the robot restarted and follows no session);
    * its ``stale`` count rose over the session's start: the robot is ignoring frames as
      duplicates, old or of a retired epoch;
    * its ``rejected`` count rose: the robot refused frames for their values;
    * a frame sent ``obey_within`` s ago (``t_s``) has not been taken (:meth:`overdue`): the
      robot obeys nothing.

    Parameters
    ----------
    start : SessionStart
        The handshake's result (epoch and baseline counters).
    obey_within : float
        s a sent frame may wait for a status frame that shows it taken (the control period).
    """

    def __init__(self, start: SessionStart, obey_within: float):
        if not (_finite_number(obey_within) and obey_within > 0):
            raise ValueError(f"StatusMonitor: obey_within = {obey_within!r} s must be > 0")
        self.epoch = start.epoch
        self.obey_within = float(obey_within)
        self._base = start.status
        self._pending: list[tuple[int, float]] = []  # (seq, session time sent), oldest first
        self.last: tuple[float, Status] | None = None  # (t, status) of the latest status checked

    def sent(self, seq: int, t: float) -> None:
        """Frame ``seq`` went out at session time ``t`` (s)."""
        self._pending.append((seq & 0xFFFF, float(t)))

    def check(self, status: Status, t: float) -> str | None:
        """A stop reason from ``status`` (received at session time ``t``), or None."""
        self.last = (t, status)
        if status.epoch != self.epoch:
            who = (f"epoch {status.epoch:#010x} (another transmitter took the robot)" if status.session
                   else "no session (the robot restarted)")  # fmt: skip
            return (f"foreign epoch: the robot's status at t = {t:.2f} s follows {who}, not this session's "
                    f"{self.epoch:#010x}")  # fmt: skip
        base = self._base
        reasons = []
        rejected = _counter_rise(status.rejected, base.rejected)
        if rejected:
            reasons.append(f"robot refusing commands: its rejected count rose by {rejected} "
                           f"({base.rejected} -> {status.rejected}) by t = {t:.2f} s: frames outside the "
                           "protocol bounds or its limits")  # fmt: skip
        stale = _counter_rise(status.stale, base.stale)
        if stale:
            reasons.append(f"stale frames: the robot's stale count rose by {stale} ({base.stale} -> "
                           f"{status.stale}) by t = {t:.2f} s: it ignored frames as duplicates, old, or of "
                           "a retired epoch (a replay or a second host on the channel)")  # fmt: skip
        if reasons:
            return "; ".join(reasons)
        self._pending = [(seq, ts) for seq, ts in self._pending if (status.last_seq - seq) & 0xFFFF >= 0x8000]
        return None

    def overdue(self, t: float) -> str | None:
        """A stop reason when the oldest frame not yet taken was sent ``obey_within`` s or more
        before session time ``t`` and the robot has reported since (a status frame received
        after it: the robot talks, but did not take it), else None. A robot that went silent
        is the session's ``status_timeout`` failsafe."""
        if not self._pending or t - self._pending[0][1] < self.obey_within - 1e-9:
            return None
        seq, sent = self._pending[0]
        if self.last is None or self.last[0] <= sent:
            return None
        tl, st = self.last
        seen = (f"its last status, t = {tl:.2f} s: last_seq {st.last_seq}, fins {st.fin_state_name}, "
                f"{st.accepted} obeyed")  # fmt: skip
        return (f"robot not obeying: frame {seq} sent at t = {sent:.2f} s not taken within t_s = "
                f"{self.obey_within:g} s ({seen})")


#: Environment variable naming the link key file (overrides ``[link] key_file`` of data/live.toml).
KEY_FILE_ENV = "FISHLAB_LINK_KEY_FILE"


def load_key(path) -> bytes:
    """The link key in file ``path``: 64 hexadecimal digits (32 bytes; whitespace around them is
    ignored), as ``python -m fishlab.hardware.firmware --new-key PATH`` writes it.

    The file must lie outside the repository (a key is never committed; the shared test vectors
    carry only a test key) and, on POSIX, be readable by its owner only (``chmod 600``).

    Raises
    ------
    ParameterError
        Naming the file: missing, a folder, inside the repository, readable by others, or not
        one key.
    """
    from fishlab.config import CHECKOUT, ParameterError

    p = Path(path).expanduser()
    try:
        resolved = p.resolve()
        info = p.stat()
    except FileNotFoundError:
        raise ParameterError(f"{p}: link key file not found") from None
    except OSError as exc:
        raise ParameterError(f"{p}: link key file cannot be read ({exc.strerror or exc})") from None
    if not p.is_file():
        raise ParameterError(f"{p}: the link key file is not a file")
    if CHECKOUT is not None and resolved.is_relative_to(CHECKOUT.resolve()):
        raise ParameterError(f"{p}: a link key file inside the repository ({CHECKOUT}) would be committed "
                             "one day; keep it outside (e.g. ~/.config/fishlab/robot.key)")  # fmt: skip
    if os.name == "posix" and info.st_mode & 0o077:
        raise ParameterError(f"{p}: the link key file is readable by others (mode {info.st_mode & 0o777:o}); "
                             f"chmod 600 {p}")  # fmt: skip
    if info.st_size > 256:
        raise ParameterError(f"{p}: not a link key file ({info.st_size} bytes; a key is 64 hex digits)")
    try:
        text = p.read_text(encoding="ascii").strip()
        key = bytes.fromhex(text)
    except (UnicodeDecodeError, ValueError):
        key = b""
    if len(key) != KEY_LEN or len(text) != 2 * KEY_LEN:
        raise ParameterError(f"{p}: not a link key file (one line of {2 * KEY_LEN} hexadecimal digits)")
    return key


def configured_key_file(setting: str = "") -> Path | None:
    """The link key file a host uses: ``$FISHLAB_LINK_KEY_FILE`` if set, else ``setting`` (the
    ``[link] key_file`` of data/live.toml), else None (no key: the unauthenticated mode). The
    special value ``"none"`` (either place) means no key."""
    value = os.environ.get(KEY_FILE_ENV, "").strip() or (setting or "").strip()
    if not value or value.lower() == "none":
        return None
    return Path(value).expanduser()


def new_key_file(path) -> Path:
    """Write a fresh random link key (``secrets.token_bytes``) to ``path`` as :func:`load_key`
    reads it, readable by its owner only; refuses an existing file or a path inside the
    repository (ParameterError)."""
    from fishlab.config import CHECKOUT, ParameterError

    p = Path(path).expanduser()
    if CHECKOUT is not None and p.resolve().is_relative_to(CHECKOUT.resolve()):
        raise ParameterError(f"{p}: a link key is never written inside the repository ({CHECKOUT})")
    p.parent.mkdir(parents=True, exist_ok=True)
    try:
        fd = os.open(p, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except FileExistsError:
        raise ParameterError(f"{p}: exists; a link key is not overwritten (remove it first)") from None
    with os.fdopen(fd, "w", encoding="ascii") as fh:
        fh.write(secrets.token_bytes(KEY_LEN).hex() + "\n")
    return p
