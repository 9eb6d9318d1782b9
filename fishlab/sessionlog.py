"""The live-session log: one folder per session with ``header.json`` and ``log.csv``.

A live session (or a simulated experiment) writes one CSV row per camera frame / control step;
each row is flushed and ``os.fsync``-ed, so after a crash everything up to the last complete
line is readable (:func:`read_session` drops a truncated or damaged last line, and reports it).
``header.json`` is written atomically (temporary file, fsync, rename, fsync of the folder) and
rewritten the same way by :meth:`SessionLog.close` with the reason the session ended. The column
list and the header keys are documented in ``data/README.md``. CSV and JSON only, never pickle.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import time
from pathlib import Path

import numpy as np

__all__ = ["COLUMNS", "FLAGS", "STATUS_COLUMNS", "SessionLog", "read_session", "read_status", "git_commit"]

#: CSV columns in order, with their units (the README table is generated from the same list).
COLUMNS: tuple[tuple[str, str, str], ...] = (
    ("t", "s", "time since the session started"),
    ("X_meas", "m", "measured X (mean of the two markers); NaN when no marker pair was found"),
    ("Y_meas", "m", "measured Y; NaN when missing"),
    ("psi_meas", "rad", "measured heading, wrapped to [-pi, pi); NaN when missing"),
    ("X_est", "m", "observer estimate of X"),
    ("Y_est", "m", "observer estimate of Y"),
    ("psi_est", "rad", "observer estimate of the heading (unwrapped)"),
    ("vx_est", "m/s", "observer estimate of v_cx (body-fixed surge)"),
    ("vy_est", "m/s", "observer estimate of v_cy (body-fixed sway)"),
    ("wz_est", "rad/s", "observer estimate of omega_z"),
    ("X_ref", "m", "reference X_r (NaN when no reference, e.g. identification runs)"),
    ("Y_ref", "m", "reference Y_r"),
    ("psi_ref", "rad", "reference psi_r"),
    ("gamma_AR", "rad", "commanded right-fin amplitude in force at t"),
    ("gamma_AL", "rad", "commanded left-fin amplitude in force at t"),
    ("zeta", "-", "commanded power/recovery ratio zeta_f in force at t"),
    ("beat_time", "s", "time since the current fin beat started (phase of eq. 9); NaN if unknown"),
    ("solve_time", "s", "controller wall-clock time of the step that produced the command"),
    ("flags", "-", "bit mask, see FLAGS"),
    ("latency", "s", "control steps: wall-clock time from the frame's read to the command written"),
    ("X_fb", "m", "control steps: X the controller was given (the loop's feedback view)"),
    ("Y_fb", "m", "control steps: Y the controller was given"),
    ("psi_fb", "rad", "control steps: heading the controller was given (branch nearest psi_ref)"),
    ("vx_fb", "m/s", "control steps: v_cx the controller was given"),
    ("vy_fb", "m/s", "control steps: v_cy the controller was given"),
    ("wz_fb", "rad/s", "control steps: omega_z the controller was given (these seven: NaN on other rows)"),
)

#: Bits of the ``flags`` column.
FLAGS = {
    "pose_missing": 1,  # no marker pair in this frame (X_meas, Y_meas, psi_meas are NaN)
    "estimate_invalid": 2,  # observer in warm-up or beyond max_gap
    "command_saturated": 4,  # the controller's command was clipped to the fin-beat bounds
    "link_error": 8,  # the command could not be sent / was not acknowledged
    "new_command": 16,  # a new command was issued at this row (a control step)
    "camera_fault": 32,  # the camera repeated its frame, gave none, or its read blocked (an outage)
    "steps_skipped": 64,  # control steps were wholly missed before this one (a stall), not replayed
    "step_late": 128,  # this row's control step came more than a frame period after its boundary
}

_NAMES = tuple(c[0] for c in COLUMNS)


def _write_header(folder: Path, header: dict, where: str) -> None:
    """Write ``header.json`` atomically: a temporary file, fsync, rename over, fsync the folder
    (after a crash the header is the old one or the new one, never half of one)."""
    try:
        text = json.dumps(header, indent=2, sort_keys=True, allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{where}: header is not JSON-serialisable ({exc})") from None
    tmp = folder / ".header.json.tmp"
    with tmp.open("w", encoding="utf-8") as fh:
        fh.write(text + "\n")
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, folder / "header.json")
    if hasattr(os, "O_DIRECTORY"):  # POSIX: make the rename itself durable
        fd = os.open(folder, os.O_RDONLY | os.O_DIRECTORY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def git_commit(path=None) -> str | None:
    """The repository's current commit hash, or None when git or the repository is unavailable."""
    cwd = Path(__file__).resolve().parent if path is None else Path(path)
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=cwd, capture_output=True, text=True, timeout=5, check=False
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() if out.returncode == 0 and out.stdout.strip() else None


def _format(value) -> str:
    v = float(value)
    if math.isnan(v):
        return "nan"
    if not math.isfinite(v):
        raise ValueError(f"session log values must be finite or NaN, got {value!r}")
    return format(v, ".10g")  # 10 significant digits: 0.1 um at 10 m, 1 us at 1e4 s


class SessionLog:
    """Append-only writer of one session folder (use :meth:`create`).

    Every :meth:`append` writes one CSV line, flushes it and calls ``os.fsync``.
    Usable as a context manager (closes the file).
    """

    def __init__(self, folder: Path, handle):
        self.folder = Path(folder)
        self._fh = handle
        self._header: dict | None = None
        self.rows = 0

    @classmethod
    def create(cls, folder, header: dict, overwrite: bool = False) -> SessionLog:
        """Create ``folder`` with ``header.json`` and ``log.csv`` (column row only).

        Parameters
        ----------
        folder : path
            Created if needed; refuses to overwrite an existing log unless ``overwrite``.
        header : dict
            JSON-serialisable session description (parameters, gains, calibration, ...). The keys
            ``format``, ``columns``, ``units`` and ``git_commit`` are added (the commit when
            available and not given).
        """
        folder = Path(folder)
        if not isinstance(header, dict):
            raise ValueError("SessionLog.create: header must be a dict")
        folder.mkdir(parents=True, exist_ok=True)
        log = folder / "log.csv"
        if log.exists() and not overwrite:
            raise ValueError(f"SessionLog.create: {log} exists (pass overwrite=True to replace it)")
        full = dict(header)
        full.setdefault("git_commit", git_commit())
        full["format"] = "fishlab-session-1"
        full["columns"] = list(_NAMES)
        full["units"] = {name: unit for name, unit, _ in COLUMNS}
        duplicates = sorted({n for n in _NAMES if _NAMES.count(n) > 1})
        if duplicates:
            raise ValueError(f"SessionLog.create: duplicate column names {duplicates}")
        _write_header(folder, full, "SessionLog.create")
        fh = log.open("w", encoding="utf-8", newline="")
        fh.write(",".join(_NAMES) + "\n")
        fh.flush()
        os.fsync(fh.fileno())
        out = cls(folder, fh)
        out._header = full
        return out

    def append(self, row: dict) -> None:
        """Write one row (keys = :data:`COLUMNS` names; missing numeric keys are NaN, ``flags`` 0).

        Unknown keys raise ``ValueError``; the line is flushed and fsync-ed.
        """
        if self._fh is None:
            raise ValueError("SessionLog.append: log is closed")
        unknown = set(row) - set(_NAMES)
        if unknown:
            raise ValueError(f"SessionLog.append: unknown columns {sorted(unknown)}")
        if "t" not in row:
            raise ValueError("SessionLog.append: column 't' is required")
        flags = int(row.get("flags", 0))
        if flags < 0:
            raise ValueError("SessionLog.append: flags must be >= 0")
        cells = [_format(row.get(name, math.nan)) for name in _NAMES[:-1]] + [str(flags)]
        self._fh.write(",".join(cells) + "\n")
        self._fh.flush()
        os.fsync(self._fh.fileno())
        self.rows += 1

    _status_fh = None  # status.csv, opened by the first append_status

    def append_status(self, row: dict) -> None:
        """Write one robot status frame to ``status.csv`` (keys = :data:`STATUS_COLUMNS` names;
        the file and its column row are created by the first call). Flushed and fsync-ed."""
        if self._fh is None:
            raise ValueError("SessionLog.append_status: log is closed")
        unknown = set(row) - set(_STATUS_NAMES)
        if unknown or "t" not in row:
            raise ValueError(f"SessionLog.append_status: unknown columns {sorted(unknown)} or no 't'")
        if self._status_fh is None:
            self._status_fh = (self.folder / "status.csv").open("w", encoding="utf-8", newline="")
            self._status_fh.write(",".join(_STATUS_NAMES) + "\n")
        self._status_fh.write(",".join(_format(row.get(name, math.nan)) for name in _STATUS_NAMES) + "\n")
        self._status_fh.flush()
        os.fsync(self._status_fh.fileno())

    def close(self, reason: str | None = None) -> None:
        """Close the CSV files (idempotent). With ``reason`` (why the session ended), the header
        gets an ``end`` record ``{"reason", "rows", "ended_unix"}``, written atomically."""
        if self._status_fh is not None:
            self._status_fh.close()
            self._status_fh = None
        if self._fh is not None:
            self._fh.close()
            self._fh = None
            if reason is not None and self._header is not None:
                end = {"reason": str(reason), "rows": self.rows, "ended_unix": time.time()}
                _write_header(self.folder, {**self._header, "end": end}, "SessionLog.close")

    def __enter__(self) -> SessionLog:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def read_session(folder, strict: bool = True) -> tuple[dict, dict[str, np.ndarray]]:
    """Read a session folder written by :class:`SessionLog`; a damaged log loses only the
    damaged part.

    Parameters
    ----------
    folder : path
    strict : bool
        True: a damaged line before the last one raises ``ValueError`` naming it. False: it is
        skipped (and reported).

    Returns
    -------
    header : dict
        The parsed ``header.json``, plus ``read_warnings``: a list of what was dropped or renamed
        while reading (empty for an intact log). The ``end`` record (why the session ended) is
        there when the session closed its log.
    data : dict of ndarray
        One float array per column (``flags`` as int64), all complete lines. A truncated,
        malformed or non-UTF-8 *last* line (an interrupted write) is dropped; a repeated column
        name keeps its first column under the name and the others as ``name.1``, ``name.2`` (as
        pandas does).

    Raises
    ------
    ValueError
        One, naming the file: ``header.json`` or ``log.csv`` missing, unreadable, not UTF-8, not
        valid JSON or not a JSON object; no column row; the needed columns absent; with
        ``strict``, a damaged line before the last.
    """
    folder = Path(folder)
    head_path, log_path = folder / "header.json", folder / "log.csv"
    try:
        header = json.loads(head_path.read_bytes().decode("utf-8"))
    except FileNotFoundError:
        raise ValueError(f"read_session: {head_path} not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"read_session: {head_path} cannot be read ({exc})") from None
    except (json.JSONDecodeError, RecursionError) as exc:
        raise ValueError(f"read_session: {head_path} is not valid JSON ({exc})") from None
    if not isinstance(header, dict):
        raise ValueError(f"read_session: {head_path} is not a JSON object (got a {type(header).__name__})")
    try:
        raw = log_path.read_bytes()
    except FileNotFoundError:
        raise ValueError(f"read_session: {log_path} not found") from None
    except OSError as exc:
        raise ValueError(f"read_session: {log_path} cannot be read ({exc})") from None
    warnings: list[str] = []
    complete = raw.endswith(b"\n")
    lines = raw.split(b"\n")
    if complete:
        lines = lines[:-1]
    if not lines or not lines[0].strip():
        raise ValueError(f"read_session: {log_path} has no column row")
    try:
        names = lines[0].decode("utf-8").strip("\r").split(",")
    except UnicodeDecodeError:
        raise ValueError(f"read_session: {log_path} column row is not UTF-8") from None
    names = _unique_names(names, warnings, log_path)
    missing = [n for n in ("t", "X_meas", "Y_meas", "psi_meas") if n not in names]
    if missing:
        raise ValueError(f"read_session: {log_path} lacks columns {missing}")
    body = lines[1:]
    if not complete and body:
        warnings.append(f"line {len(body) + 1}: cut mid-write, dropped")
        body = body[:-1]  # the last line was cut mid-write
    values = []
    for k, line in enumerate(body):
        try:
            cells = line.decode("utf-8").strip("\r").split(",")
            if len(cells) != len(names):
                raise ValueError(f"{len(cells)} cells for {len(names)} columns")
            values.append([float(c) for c in cells])
        except ValueError as exc:  # UnicodeDecodeError is a ValueError
            why = "not UTF-8" if isinstance(exc, UnicodeDecodeError) else str(exc)
            if k == len(body) - 1 or not strict:
                warnings.append(f"line {k + 2}: damaged ({why}), dropped")
                continue
            raise ValueError(f"read_session: {log_path} line {k + 2} is malformed ({why})") from None
    arr = np.array(values, dtype=float).reshape(-1, len(names))
    data = {name: arr[:, j].copy() for j, name in enumerate(names)}
    if "flags" in data:
        finite = np.isfinite(data["flags"])
        data["flags"] = np.where(finite, data["flags"], 0).astype(np.int64)
    header["read_warnings"] = warnings
    return header, data


def _unique_names(names: list[str], warnings: list[str], path: Path) -> list[str]:
    """The column names with repeats renamed ``name.1``, ``name.2``, ... as pandas does
    (reported in ``warnings``)."""
    seen: dict[str, int] = {}
    out = []
    for name in names:
        seen[name] = seen.get(name, 0) + 1
        if seen[name] > 1:
            new = f"{name}.{seen[name] - 1}"
            warnings.append(f"{path.name}: column '{name}' repeated; the repeat is read as '{new}'")
            name = new
        out.append(name)
    return out


#: Columns of ``status.csv``: the robot's status frames (protocol v2), one row per frame received.
STATUS_COLUMNS: tuple[tuple[str, str, str], ...] = (
    ("t", "s", "session time the status frame was received"),
    ("epoch", "-", "session epoch the robot follows (0: none yet)"),
    ("seq", "-", "the robot's status-frame counter (uint16)"),
    ("last_seq", "-", "last host sequence number the robot took in order"),
    ("fin_state", "-", "0 neutral, 1 beating, 2 stopped, 3 neutral by the watchdog"),
    ("watchdog", "-", "0 disarmed, 1 armed, 2 tripped"),
    ("flags", "-", "bit 0 session known, bit 1 / 2 right / left servo rate-limited"),
    ("watchdog_left", "s", "time until the robot's watchdog trips (0 unless armed)"),
    ("supply_voltage", "V", "the robot's supply voltage; NaN when not measured"),
    ("uptime", "s", "time since the robot started"),
    ("accepted", "-", "frames obeyed (low 16 bits)"),
    ("bad_frames", "-", "frames with a bad CRC or malformed (low 16 bits)"),
    ("rejected", "-", "frames refused: protocol bounds or the robot's limits (low 16 bits)"),
    ("stale", "-", "duplicates, older sequence numbers, earlier epochs (low 16 bits)"),
    ("lost", "-", "sequence numbers lost within the epoch (low 16 bits)"),
    ("auth_failures", "-", "frames the robot dropped for their MAC: wrong, missing, or without a key"),
    ("fingerprint", "-", "the robot's limits fingerprint (uint32; RobotLimits.fingerprint)"),
    ("authenticated", "-", "1: the status frame carried a valid MAC (authenticated mode)"),
)
_STATUS_NAMES = tuple(c[0] for c in STATUS_COLUMNS)
#: The columns of logs written before the authenticated mode (read with the others NaN).
_STATUS_NAMES_V1 = _STATUS_NAMES[:15]


def read_status(folder) -> dict[str, np.ndarray]:
    """The robot status frames of a session folder (``status.csv``), one float array per column
    (empty arrays when the session received none). A truncated or damaged line (also one that
    is not UTF-8) is dropped; a wrong column row raises ``ValueError`` naming the file."""
    path = Path(folder) / "status.csv"
    if not path.exists():
        return {name: np.zeros(0) for name in _STATUS_NAMES}
    try:
        lines = path.read_bytes().split(b"\n")[:-1]  # complete lines only: a cut last line is dropped
    except OSError as exc:
        raise ValueError(f"read_status: {path} cannot be read ({exc})") from None
    names = lines[0].decode("utf-8", "replace").strip("\r").split(",") if lines else []
    if names not in (list(_STATUS_NAMES), list(_STATUS_NAMES_V1)):
        raise ValueError(f"read_status: {path} has not the status columns")
    missing = [math.nan] * (len(_STATUS_NAMES) - len(names))  # an older log's columns
    rows = []
    for line in lines[1:]:
        try:
            cells = [float(c) for c in line.decode("utf-8").strip("\r").split(",")]
        except ValueError:  # also UnicodeDecodeError
            continue
        if len(cells) == len(names):
            rows.append(cells + missing)
    values = np.array(rows, dtype=float).reshape(-1, len(_STATUS_NAMES))
    return {name: values[:, j].copy() for j, name in enumerate(_STATUS_NAMES)}
