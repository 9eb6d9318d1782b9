"""Which robot and which scaling functions fishlab runs: the one place that reads
``FISHLAB_ROBOT``, ``FISHLAB_SCALING`` and ``FISHLAB_ALLOW_FOREIGN_SCALING``.

Every command (``fishlab trial --robot FILE --scaling FILE``, ``simulate``, ``sweep``, ``live``)
and every notebook calls :func:`choose_robot`; so do the defaults of
:func:`fishlab.experiment.simulation.run_trial` (``robot=None``, ``scaling="identified"``), of
:class:`fishlab.hardware.live.Session` and of :class:`fishlab.experiment.sweep.TrialSpec` (which
writes the chosen files into the spec when it is made, so a sweep's workers never read the
environment). Without the variables the choice is Table I (``data/robot.toml``) with its
identified scaling (``data/scaling.toml``), as before.

A scaling file names the robot file it was identified for (``[provenance] robot_file`` and
``robot_sha256``, the SHA-256 of that file's bytes). A scaling made for another robot is
refused (:class:`ForeignScalingError`, naming both files and their digests) when it is used,
unless the override is given (``allow_foreign=True``: ``--allow-foreign-scaling``,
``FISHLAB_ALLOW_FOREIGN_SCALING=1``). A robot of your own without a scaling of its own
therefore needs ``fishlab scaling --robot FILE --out FILE`` first, or ``--scaling unit`` (K = 1).
The check is made only where the scaling is used (the backstepping controller, the averaged
model as the plant), so a notebook or a PID trial on your robot runs without one.
"""

from __future__ import annotations

import functools
import hashlib
import os
from dataclasses import dataclass, field
from pathlib import Path

from fishlab.params import ParameterError, RobotParams, data_path
from fishlab.scaling.store import SCALING_FILE, _load_raw, controller_scaling, default_scaling, load_scaling

__all__ = [
    "ROBOT_ENV",
    "SCALING_ENV",
    "FOREIGN_ENV",
    "ForeignScalingError",
    "RobotChoice",
    "choose_robot",
    "check_scaling_robot",
    "file_sha256",
]

#: The environment variable naming the robot file (default ``data/robot.toml``, Table I).
ROBOT_ENV = "FISHLAB_ROBOT"
#: The environment variable naming the scaling file, or ``unit`` (K = 1); default the robot's own
#: identified scaling (``data/scaling.toml`` for Table I).
SCALING_ENV = "FISHLAB_SCALING"
#: Set to 1 to use a scaling file identified for another robot (the explicit override).
FOREIGN_ENV = "FISHLAB_ALLOW_FOREIGN_SCALING"

_TRUE = ("1", "true", "True", "yes")


class ForeignScalingError(ParameterError):
    """A scaling file identified for another robot file than the one it is used with."""


def file_sha256(path) -> str:
    """SHA-256 (hex) of a file's bytes."""
    path = Path(path)
    return _sha256(path.resolve(), _stamp(path))


@functools.lru_cache(maxsize=64)
def _sha256(path: Path, stamp: tuple) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@functools.lru_cache(maxsize=64)
def _provenance(path: Path, stamp: tuple) -> tuple[str, str, str]:
    """``(robot_file, robot_sha256, method)`` of a scaling file's ``[provenance]`` (validated by
    :func:`fishlab.scaling.load_scaling`'s schema). ``stamp`` (mtime, size) keys the cache."""
    load_scaling(path)  # the whole file is valid
    prov = _load_raw(path)["provenance"]
    return str(prov["robot_file"]), str(prov["robot_sha256"]), str(prov["method"])


def _stamp(path: Path) -> tuple:
    st = path.stat()
    return (st.st_mtime_ns, st.st_size)


def check_scaling_robot(scaling_file, robot_file, allow_foreign: bool = False) -> None:
    """Raise :class:`ForeignScalingError` unless ``scaling_file`` was identified for ``robot_file``.

    The scaling file's ``[provenance] robot_sha256`` must be the SHA-256 of the robot file's bytes
    (a copy of the file under another name is the same robot; a changed value is another), and
    its ``method`` must not name a robot variant (a variant's scaling, e.g.
    ``data/scaling_slender_body_yaw.toml``, is for the variant of its robot file, not for the file
    itself). ``allow_foreign``: return without checking (the explicit override).
    """
    if allow_foreign:
        return
    scaling_file, robot_file = Path(scaling_file), Path(robot_file)
    named, sha, method = _provenance(scaling_file.resolve(), _stamp(scaling_file))
    actual = file_sha256(robot_file)
    how = (f"identify one for it (`fishlab scaling --robot {robot_file} --out my_scaling.toml`) and "
           f"pass it (--scaling FILE or {SCALING_ENV}=FILE), run with K = 1 (--scaling unit or "
           f"{SCALING_ENV}=unit), or use this one anyway (--allow-foreign-scaling or {FOREIGN_ENV}=1)")
    if sha != actual:
        raise ForeignScalingError(
            f"{scaling_file}: [provenance] robot_sha256 = {sha[:12]}... names the robot file {named}, not "
            f"{robot_file} (sha256 {actual[:12]}...): this scaling was identified for another robot; {how}"
        )
    if method.startswith("robot variant"):
        variant = method.split(":", 1)[0]
        raise ForeignScalingError(
            f"{scaling_file}: [provenance] method names a {variant}, not the robot of {robot_file} "
            f"itself; {how}"
        )


@functools.lru_cache(maxsize=16)
def _fitted(path: Path, stamp: tuple):
    return load_scaling(path)


@functools.lru_cache(maxsize=64)
def _load_robot(path: Path, stamp: tuple) -> RobotParams:
    return RobotParams.from_toml(path)


def _relative(path: Path) -> str:
    """A path relative to the working directory when below it, else as is."""
    try:
        return str(path.relative_to(Path.cwd()))
    except ValueError:
        return str(path)


@dataclass(frozen=True)
class RobotChoice:
    """The robot and scaling fishlab runs (:func:`choose_robot`).

    Attributes
    ----------
    robot : RobotParams
        Loaded from ``robot_file``.
    robot_file : Path
        Absolute path of the robot file.
    scaling_file : Path or None
        Absolute path of the scaling file; None: K = 1 (``unit``).
    allow_foreign : bool
        Use a scaling identified for another robot (the explicit override).
    robot_sha256 : str
        SHA-256 of the robot file's bytes.
    is_table_i : bool
        Whether the robot file is Table I's (``data/robot.toml``, by content).
    """

    robot: RobotParams = field(repr=False)
    robot_file: Path
    scaling_file: Path | None
    allow_foreign: bool = False
    robot_sha256: str = field(default="", repr=False)
    is_table_i: bool = False

    @property
    def is_default(self) -> bool:
        """Table I with its shipped identified scaling (the choice without any variable)."""
        return self.is_table_i and self.scaling_file == SCALING_FILE.resolve()

    def check(self) -> None:
        """Raise :class:`ForeignScalingError` when the scaling file was identified for another
        robot (:func:`check_scaling_robot`); K = 1 always passes."""
        if self.scaling_file is not None:
            check_scaling_robot(self.scaling_file, self.robot_file, self.allow_foreign)

    def scaling(self):
        """The controllers' scaling (:func:`fishlab.scaling.controller_scaling` of the file, the
        functions that pass their held-out validation), None for K = 1; checked first (:meth:`check`)."""
        self.check()
        return None if self.scaling_file is None else controller_scaling(self.scaling_file)

    def fitted_scaling(self):
        """Every identified function as fitted (:func:`fishlab.scaling.load_scaling`), None for
        K = 1; checked first."""
        self.check()
        if self.scaling_file is None:
            return None
        if self.scaling_file == SCALING_FILE.resolve():
            return default_scaling()
        return _fitted(self.scaling_file, _stamp(self.scaling_file))

    def variant_scaling_file(self, variant: str) -> Path:
        """The identified scaling file of a robot variant (:data:`fishlab.scaling.VARIANTS`) of
        this robot: the shipped ``data/scaling_<variant>.toml``, identified for Table I's variant.
        For another robot it is refused (:class:`ForeignScalingError`) unless the override is
        given: the notebooks' variant studies are Table I's."""
        from fishlab.scaling.store import variant_scaling_file

        path = variant_scaling_file(variant)
        if not (self.is_table_i or self.allow_foreign):
            raise ForeignScalingError(
                f"{path}: identified for the {variant!r} variant of Table I's robot (data/robot.toml), not "
                f"of {self.robot_file}: the variant study is Table I's; use this scaling for your robot's "
                f"variant anyway with {FOREIGN_ENV}=1"
            )
        return path

    def scaling_name(self) -> str:
        """``"unit"`` or the scaling file's path (a :class:`fishlab.sweep.TrialSpec` ``scaling``)."""
        return "unit" if self.scaling_file is None else str(self.scaling_file)

    def describe(self, relative: bool = True) -> str:
        """One line: which robot and scaling, with their digests (for printing and tables); paths
        relative to the working directory when below it (``relative``), else absolute."""
        _short = _relative if relative else str
        robot = f"robot {_short(self.robot_file)} (sha256 {self.robot_sha256[:12]}"
        robot += ", Table I)" if self.is_table_i else ")"
        if self.scaling_file is None:
            return f"{robot}; scaling K = 1 (unit)"
        scaling = f"scaling {_short(self.scaling_file)}"
        try:
            check_scaling_robot(self.scaling_file, self.robot_file)
            return f"{robot}; {scaling} (identified for this robot)"
        except ForeignScalingError:
            return f"{robot}; {scaling} (identified for ANOTHER robot" + (
                ", used: override given)" if self.allow_foreign else ", refused where it is used)")

    def environment(self) -> dict[str, str]:
        """The variables that make :func:`choose_robot` give this choice in another process."""
        env = {ROBOT_ENV: str(self.robot_file), SCALING_ENV: self.scaling_name()}
        if self.allow_foreign:
            env[FOREIGN_ENV] = "1"
        return env


_MEMO: dict = {}


def choose_robot(robot=None, scaling=None, allow_foreign: bool | None = None) -> RobotChoice:
    """The robot and scaling to run: the arguments, else the environment, else Table I.

    Parameters
    ----------
    robot : path-like, optional
        A robot file laid out like ``data/robot.toml``. Default ``$FISHLAB_ROBOT``, else
        ``data/robot.toml``.
    scaling : path-like or {"identified", "unit"}, optional
        A scaling file, ``"unit"`` (K = 1) or ``"identified"`` (the shipped ``data/scaling.toml``,
        identified for Table I). Default ``$FISHLAB_SCALING``, else ``"identified"``.
    allow_foreign : bool, optional
        Use a scaling identified for another robot. Default ``$FISHLAB_ALLOW_FOREIGN_SCALING``
        (1/true/yes), else False.

    Raises
    ------
    ParameterError
        Naming the argument or variable: a robot or scaling file that does not exist, or a robot
        file that is not valid (its own message names the key and bound). A scaling for another
        robot is refused only where it is used (:meth:`RobotChoice.scaling`).
    """
    key = (None if robot is None else os.fspath(robot), None if scaling is None else os.fspath(scaling),
           allow_foreign, os.environ.get(ROBOT_ENV), os.environ.get(SCALING_ENV), os.environ.get(FOREIGN_ENV),
           os.getcwd())  # fmt: skip
    memo = _MEMO.get(key)
    if memo is not None and all(_stamp_or_none(p) == stamp for p, stamp in memo[1]):
        return memo[0]
    choice = _choose(robot, scaling, allow_foreign)
    files = [choice.robot_file, data_path("robot.toml")]
    if choice.scaling_file is not None:
        files.append(choice.scaling_file)
    _MEMO[key] = (choice, [(p, _stamp_or_none(p)) for p in files])
    return choice


def _stamp_or_none(path: Path):
    try:
        st = os.stat(path)
    except OSError:
        return None
    return (st.st_mtime_ns, st.st_size)


def _choose(robot, scaling, allow_foreign) -> RobotChoice:
    robot_from = "robot"
    if robot is None and os.environ.get(ROBOT_ENV):
        robot, robot_from = os.environ[ROBOT_ENV], ROBOT_ENV
    path = data_path("robot.toml") if robot is None else Path(robot).expanduser()
    if not path.is_file():
        raise ParameterError(f"{robot_from}={robot}: no such robot file")
    path = path.resolve()
    robot_params = _load_robot(path, _stamp(path))
    scaling_from = "scaling"
    if scaling is None and os.environ.get(SCALING_ENV):
        scaling, scaling_from = os.environ[SCALING_ENV], SCALING_ENV
    if scaling is None or (isinstance(scaling, str) and scaling in ("identified", "default")):
        scaling_file = SCALING_FILE.resolve()
    elif isinstance(scaling, str) and scaling == "unit":
        scaling_file = None
    else:
        scaling_file = Path(scaling).expanduser()
        if not scaling_file.is_file():
            raise ParameterError(f"{scaling_from}={scaling}: no such scaling file (or 'unit' for K = 1)")
        scaling_file = scaling_file.resolve()
        _fitted(scaling_file, _stamp(scaling_file))  # a valid file: the loader names the key
    if allow_foreign is None:
        allow_foreign = os.environ.get(FOREIGN_ENV, "0") in _TRUE
    sha = file_sha256(path)
    return RobotChoice(robot_params, path, scaling_file, bool(allow_foreign), sha,
                       sha == file_sha256(data_path("robot.toml")))
