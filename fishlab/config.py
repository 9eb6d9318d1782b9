"""One strict TOML reader for every data file, and where the data files live.

Every parameter of fishlab has one source, a TOML file in ``data/``; every loader reads it
through :func:`read_toml_strict` (sections and keys must match a schema exactly, numbers are
typed) and raises :class:`ParameterError` naming the file, the key and the bound.

May import: the standard library only (this is the bottom of the package).
"""

from __future__ import annotations

import hashlib
import importlib.resources
import json
import math
import os
import tomllib
from pathlib import Path
from typing import NamedTuple

__all__ = [
    "CHECKOUT",
    "DATA_DIR",
    "INPUT_SCOPES",
    "MAX_FILE_SIZE",
    "MAX_NESTING",
    "Bound",
    "ParameterError",
    "check_bounds",
    "data_path",
    "fingerprint",
    "input_digests",
    "input_files",
    "load_toml_table",
    "read_toml",
    "read_toml_strict",
    "results_root",
    "schema_keys",
    "sessions_root",
]

def _package_root() -> Path:
    return Path(str(importlib.resources.files("fishlab")))


def _find_checkout() -> Path | None:
    root = _package_root().resolve().parent
    if (root / "pyproject.toml").is_file() and (root / "notebooks").is_dir() and (root / "data").is_dir():
        return root
    return None


def _find_data_dir() -> Path:
    # an installed wheel carries the data files inside the package (``fishlab/data``, built from
    # the top-level ``data/``); a checkout (editable install or PYTHONPATH) reads ``data/`` itself
    for candidate in (_package_root() / "data", _package_root().resolve().parent / "data"):
        if (candidate / "robot.toml").is_file():
            return candidate
    raise FileNotFoundError(
        f"fishlab: no data folder with robot.toml next to the package ({_package_root()}); "
        "reinstall fishlab (the wheel ships it) or run from a checkout"
    )


#: The repository root when fishlab runs from a checkout (editable install), else None.
CHECKOUT: Path | None = _find_checkout()

#: The data folder: ``fishlab/data`` inside an installed wheel, ``data/`` in a checkout. The
#: top-level ``data/`` is the single source; the wheel's copy is made from it at build time.
DATA_DIR: Path = _find_data_dir()


def results_root() -> Path:
    """Where generated results go: ``$FISHLAB_RESULTS``, else ``results/`` of the checkout, else
    ``./results`` in the working directory (an installed wheel has no checkout)."""
    env = os.environ.get("FISHLAB_RESULTS")
    if env:
        return Path(env)
    return (CHECKOUT if CHECKOUT is not None else Path.cwd()) / "results"


def sessions_root() -> Path:
    """Default folder of live-session logs: ``data/sessions`` of the checkout (git-ignored), else
    ``./sessions`` in the working directory (never inside an installed package)."""
    return CHECKOUT / "data" / "sessions" if CHECKOUT is not None else Path.cwd() / "sessions"


# --- the inputs a result depends on ------------------------------------------------------------
#: The scopes of :func:`input_files`.
INPUT_SCOPES = ("code", "results")
#: Folders under ``data/`` that hold no inputs: a user's live-session logs (git-ignored).
_DATA_NOT_INPUTS = ("sessions", "__pycache__")


def input_files(scope: str = "code", checkout: Path | None = None) -> list[tuple[str, Path]]:
    """The files a result depends on, as ``(name, path)`` pairs in a fixed order.

    ``scope="code"``: the package's ``.py`` sources and ``data/*.toml`` (named ``fishlab/...``
    and ``data/<file>``, in an installed wheel too): what a closed-loop trial depends on, the key
    of the sweep cache (:func:`fishlab.experiment.sweep.code_hash`).

    ``scope="results"``: what ``fishlab reproduce``'s results depend on, in a checkout (default
    :data:`CHECKOUT`, or the repository root ``checkout``): ``fishlab/**/*.py``, every file under
    ``data/`` but its documentation (``*.md``) and the git-ignored session logs
    (``data/sessions/``), and the notebooks ``notebooks/NN_*.ipynb``. What cannot change a result
    is left out: ``tests/``, ``benchmarks/``, ``docs/``, ``README.md``.

    Raises ``ValueError`` for another scope, ``RuntimeError`` for ``"results"`` outside a
    checkout.
    """
    if scope not in INPUT_SCOPES:
        raise ValueError(f"input_files: scope {scope!r} is not one of {INPUT_SCOPES}")
    if scope == "code":
        package = _package_root().resolve()
        files = [(p.relative_to(package.parent).as_posix(), p) for p in sorted(package.rglob("*.py"))]
        return files + [(f"data/{p.name}", p) for p in sorted(DATA_DIR.glob("*.toml"))]
    root = CHECKOUT if checkout is None else Path(checkout)
    if root is None:
        raise RuntimeError("input_files: the results' inputs (notebooks, data/) exist only in a checkout")
    root = root.resolve()
    files = [p for p in (root / "fishlab").rglob("*.py")]
    files += [p for p in (root / "data").rglob("*") if p.is_file() and p.suffix != ".md"
              and not set(p.relative_to(root / "data").parts[:-1]) & set(_DATA_NOT_INPUTS)]  # fmt: skip
    files += list((root / "notebooks").glob("[0-9][0-9]_*.ipynb"))
    return sorted((p.relative_to(root).as_posix(), p) for p in files)


def _input_bytes(path: Path) -> bytes:
    """A file's contents as an input: a notebook by its cells' types and sources only (outputs,
    execution counts and metadata cannot change what it computes), any other file as it is."""
    if path.suffix != ".ipynb":
        return path.read_bytes()
    cells = json.loads(path.read_text(encoding="utf-8"))["cells"]
    sources = [[c["cell_type"], "".join(c["source"]) if isinstance(c["source"], list) else c["source"]]
               for c in cells]  # fmt: skip
    return json.dumps(sources, ensure_ascii=False).encode()


def fingerprint(files: list[tuple[str, Path]]) -> str:
    """sha256 (hex) of ``files`` (:func:`input_files`): every name and its contents, in order."""
    h = hashlib.sha256()
    for name, path in files:
        h.update(name.encode() + b"\0" + _input_bytes(path) + b"\0")
    return h.hexdigest()


def input_digests(files: list[tuple[str, Path]]) -> dict[str, str]:
    """``{name: sha256 (hex) of its contents}`` of ``files`` (:func:`input_files`), to say which
    inputs changed when two fingerprints differ."""
    return {name: hashlib.sha256(_input_bytes(path)).hexdigest() for name, path in files}


class ParameterError(ValueError):
    """A parameter file or value is invalid; the message names file, key and bound."""


def data_path(name: str) -> Path:
    """Path of a file in the package's data folder (never relative to the working directory)."""
    return DATA_DIR / name


def _is_number(value) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


#: Largest data file accepted, in bytes (the biggest shipped file is a few kB).
MAX_FILE_SIZE = 1 << 20


def _read_text(path: Path) -> str:
    """The file's text, or one ParameterError naming it (missing, a folder, unreadable, over
    :data:`MAX_FILE_SIZE`, not UTF-8)."""
    try:
        with path.open("rb") as fh:
            data = fh.read(MAX_FILE_SIZE + 1)
    except FileNotFoundError:
        raise ParameterError(f"{path}: file not found") from None
    except IsADirectoryError:
        raise ParameterError(f"{path}: is a folder, not a TOML file") from None
    except PermissionError:
        raise ParameterError(f"{path}: cannot be read (permission denied)") from None
    except OSError as exc:
        raise ParameterError(f"{path}: cannot be read ({exc.strerror or exc})") from None
    if len(data) > MAX_FILE_SIZE:
        raise ParameterError(f"{path}: larger than {MAX_FILE_SIZE} bytes (1 MiB), not a parameter file")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data[: exc.start].count(b"\n") + 1
        raise ParameterError(f"{path}: not UTF-8 text (byte {exc.start}, line {line})") from None


def _check_numbers(path: Path, raw: dict) -> None:
    """Every number in the file, at any depth, must be finite and fit a float (no ``inf``, no
    ``nan``, no 400-digit integer)."""
    stack = [(f"[{sec}]" if isinstance(v, dict) else sec, v) for sec, v in raw.items()]
    while stack:
        where, value = stack.pop()
        if isinstance(value, dict):
            stack.extend((f"{where} {k}", v) for k, v in value.items())
        elif isinstance(value, list):
            stack.extend((f"{where}[{k}]", v) for k, v in enumerate(value))
        elif isinstance(value, int | float) and not isinstance(value, bool):
            try:
                ok = math.isfinite(float(value))
            except OverflowError:
                raise ParameterError(
                    f"{path}: {where} is an integer of {value.bit_length()} bits, too large for a "
                    "number (must be a finite number)"
                ) from None
            if not ok:
                raise ParameterError(f"{path}: {where} = {value!r} must be a finite number")


def _as_path(path) -> Path:
    try:
        return Path(path)
    except TypeError:
        raise ParameterError(f"{path!r}: not a file path") from None


#: Deepest nesting of arrays and tables accepted (a parameter file needs three or four levels).
MAX_NESTING = 32


def _check_nesting(path: Path, raw: dict) -> None:
    """No array or table nested deeper than :data:`MAX_NESTING` (later code that walks the
    values recursively, ``repr`` or ``json`` among them, would overflow Python's stack)."""
    stack = [(raw, 0)]  # the file's top-level table is level 0
    while stack:
        value, depth = stack.pop()
        if depth > MAX_NESTING:
            raise ParameterError(f"{path}: not a parameter file (arrays or tables nested deeper than "
                                 f"{MAX_NESTING} levels)")  # fmt: skip
        children = value.values() if isinstance(value, dict) else value
        stack.extend((v, depth + 1) for v in children if isinstance(v, dict | list))


def read_toml(path) -> dict:
    """Read a TOML data file through the hardened path, without a schema.

    The file must be UTF-8 text of at most :data:`MAX_FILE_SIZE` bytes and valid TOML, nested
    at most :data:`MAX_NESTING` levels, every number finite and within the float range. For
    files whose keys are optional or typed per key (a sweep spec,
    :func:`fishlab.experiment.sweep.load_sweep`); :func:`read_toml_strict` adds the schema.

    Raises
    ------
    ParameterError
        One, naming the file: missing, a folder, unreadable, too large, not UTF-8, not TOML,
        nested too deeply, a number that is not finite or too large.
    """
    path = _as_path(path)
    text = _read_text(path)
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ParameterError(f"{path}: not valid TOML ({exc})") from None
    except RecursionError:
        raise ParameterError(f"{path}: not a parameter file (arrays or tables nested too deeply)") from None
    except ValueError as exc:  # e.g. an integer beyond Python's digit limit for conversion
        raise ParameterError(f"{path}: not a parameter file ({exc})") from None
    _check_nesting(path, raw)
    _check_numbers(path, raw)
    return raw


def read_toml_strict(path: Path, kinds: dict[str, dict[str, type]]) -> dict:
    """Read a TOML file whose sections and keys must match ``kinds`` exactly.

    Parameters
    ----------
    path : Path
        The TOML file (UTF-8, at most :data:`MAX_FILE_SIZE` bytes).
    kinds : dict
        ``{section: {key: type}}``; ``float`` accepts any number (not a bool), ``bool`` only
        ``true``/``false``, other types (``int``, ``str``, ``list``) are checked with
        ``isinstance``. Every key must be present, no other section or key may appear. Every
        number, also inside lists, must be finite and within the float range.

    Returns
    -------
    dict
        The parsed file.

    Raises
    ------
    ParameterError
        One, naming file and key: the file missing, a folder, unreadable, too large, not UTF-8,
        not TOML or nested too deeply; a missing or unknown section or key, a value of the
        wrong type, a number that is not finite or too large.
    """
    path = _as_path(path)
    raw = read_toml(path)
    for section in raw:
        if section not in kinds:
            raise ParameterError(f"{path}: unknown section [{section}] (expected one of {sorted(kinds)})")
    for section, keys in kinds.items():
        if section not in raw:
            raise ParameterError(f"{path}: missing section [{section}]")
        table = raw[section]
        if not isinstance(table, dict):
            raise ParameterError(f"{path}: [{section}] must be a table")
        for key in table:
            if key not in keys:
                raise ParameterError(
                    f"{path}: [{section}] unknown key '{key}' (expected one of {sorted(keys)})"
                )
        for key, kind in keys.items():
            if key not in table:
                raise ParameterError(f"{path}: [{section}] missing key '{key}'")
            value = table[key]
            if kind is float:
                ok = _is_number(value)
            elif kind is bool:
                ok = isinstance(value, bool)
            else:
                ok = isinstance(value, kind) and not isinstance(value, bool)
            if not ok:
                expected = "a number" if kind is float else kind.__name__
                shown = repr(value) if len(repr(value)) <= 60 else repr(value)[:57] + "..."
                raise ParameterError(
                    f"{path}: [{section}] {key} = {shown} has type {type(value).__name__}, "
                    f"expected {expected}"
                )
    return raw


def load_toml_table(path: Path, schema: dict[str, dict[str, str]]) -> dict[str, float]:
    """Read a TOML file of numbers whose sections and keys must match ``schema`` exactly.

    Parameters
    ----------
    path : Path
        The TOML file.
    schema : dict
        ``{section: {key: field_name}}``; every key must be present and numeric, no other key
        may appear (see :func:`read_toml_strict`).

    Returns
    -------
    dict
        ``{field_name: float}``.

    Raises
    ------
    ParameterError
        On a missing or unknown section or key, or a non-numeric value, naming file and key.
    """
    raw = read_toml_strict(path, {sec: dict.fromkeys(keys, float) for sec, keys in schema.items()})
    return {name: float(raw[sec][key]) for sec, keys in schema.items() for key, name in keys.items()}


class Bound(NamedTuple):
    """A plausibility bound of a parameter, in the unit of its data file.

    ``lo <= value <= hi`` (``lo < value`` when ``lo_open``; ``value < hi`` when ``hi_open``);
    ``integer`` also asks for a whole number. The unit is shown in messages.
    """

    lo: float
    hi: float
    unit: str = "-"
    lo_open: bool = False
    hi_open: bool = False
    integer: bool = False

    def contains(self, value: float) -> bool:
        """True when ``value`` lies within the bound."""
        above = value > self.lo if self.lo_open else value >= self.lo
        below = value < self.hi if self.hi_open else value <= self.hi
        return above and below and (not self.integer or float(value).is_integer())

    def describe(self) -> str:
        """E.g. ``"must be > 0 and <= 50 kg"``."""
        lo = f"{'>' if self.lo_open else '>='} {self.lo:g}"
        hi = f"{'<' if self.hi_open else '<='} {self.hi:g}"
        whole = " and a whole number" if self.integer else ""
        return f"must be {lo} and {hi} {self.unit}{whole}".rstrip()


def check_bounds(source, values: dict, bounds: dict[str, Bound], where: dict[str, str]) -> None:
    """Raise one :class:`ParameterError` for the first value outside its :class:`Bound`.

    Parameters
    ----------
    source : path or str
        The file (named in the message).
    values : dict
        ``{field_name: value}`` in the file's units.
    bounds : dict
        ``{field_name: Bound}``.
    where : dict
        ``{field_name: "[section] key"}``, how the message names the key.
    """
    for name, bound in bounds.items():
        value = values[name]
        if not bound.contains(value):
            raise ParameterError(f"{source}: {where[name]} = {value!r} {bound.describe()} (plausible range)")


def schema_keys(schema: dict[str, dict[str, str]]) -> dict[str, str]:
    """``{field_name: "[section] key"}`` of a :func:`load_toml_table` schema (for messages)."""
    return {name: f"[{sec}] {key}" for sec, keys in schema.items() for key, name in keys.items()}
