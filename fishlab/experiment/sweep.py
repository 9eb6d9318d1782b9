"""Sweeps of independent closed-loop trials on dask.distributed: local by default, a cluster by
address, cached and resumable (public as :mod:`fishlab.sweep`).

A claims map, a robustness table or a Monte-Carlo study is many independent trials of
:func:`fishlab.experiment.simulation.run_trial`. Each is described by a :class:`TrialSpec` (plain,
frozen, hashable, serialisable data: controller, seed, robot overrides, reference, ...), and
:func:`run_sweep` runs a list of them on a dask cluster and returns one row per spec::

    from fishlab.sweep import TrialSpec, run_sweep
    specs = [TrialSpec(c, seed, duration=60.0, robot={"body.added_inertia": j})
             for c in ("backstepping", "pid") for seed in range(3) for j in (-2.7e-5, -2.0e-3)]
    rows = run_sweep(specs)                              # a local cluster, one worker per core
    rows = run_sweep(specs, scheduler="tcp://host:8786")  # the same sweep on a cluster

or from a grid file, ``fishlab sweep data/sweeps/example.toml`` (:func:`load_sweep`).

Schedulers
----------
``scheduler=None`` starts a :class:`distributed.LocalCluster` with one single-threaded worker
process per core (``LocalCluster(n_workers=os.cpu_count(), threads_per_worker=1,
processes=True)``, :func:`local_cluster`) and closes it afterwards; an address ``"tcp://host:port"`` or a
:class:`distributed.Client` uses that cluster (``dask scheduler`` / ``dask worker tcp://...`` on
other machines, or dask-jobqueue on Slurm/PBS); ``"serial"`` runs in this process, without dask.
No process pool of fishlab's own: dask places the tasks, runs a task whose worker died again
elsewhere, and serves its dashboard.

Determinism
-----------
A trial depends only on its spec: every random number comes from ``seed``
(:func:`fishlab.experiment.simulation.trial_seeds`), the robot, gains, scaling and reference are
built from the data files inside the task (immutable objects, built once per worker process),
nothing else is shared between trials. dask's nanny starts worker processes with ``OMP_NUM_THREADS``,
``MKL_NUM_THREADS`` and ``OPENBLAS_NUM_THREADS`` set to 1 (its
``distributed.nanny.pre-spawn-environ`` default; ``threads_per_worker=1``), fishlab's numba kernels
are serial; ``"serial"`` keeps this process's BLAS threads (the same bits, measured; slower on a
loaded machine). So the rows are bitwise
identical whatever the scheduler, except the wall-clock timings (:data:`TIMING_KEYS`:
``solve_time_s`` of :meth:`Trial.metrics`, ``wall_time_s``). A task also checks that its worker
runs the same fishlab code and data as the client (:func:`code_hash`) and fails otherwise.

Rows
----
Each row is the spec's fields (:meth:`TrialSpec.to_dict`), ``key`` (the cache key), the
:meth:`Trial.metrics` keys (the error scores, effort and solve time, then
``steady_state_orientation_error_deg``, ``fins_at_bound_fraction`` and ``wall_contact_s``),
``late_orientation_error_deg`` (the orientation error averaged over ``t >= 150 s``, deg, NaN for
shorter trials: :meth:`Trial.orientation_error_after_deg`, claim (f) of
:mod:`fishlab.experiment.claims`), ``outside_tank`` (the fraction of the frames with the robot's
centre outside the tank, :func:`outside_tank_fraction`; possible only without walls),
``wall_time_s`` (the task's wall-clock time) and ``error``
(None, or ``"Type: message"`` when the trial raised; its metrics are then NaN).

The cache
---------
A folder (default ``<results>/sweeps/<name>/``, ``<results>`` being ``$FISHLAB_RESULTS`` or the
checkout's ``results/``, :func:`fishlab.config.results_root`; ``name`` given or ``sweep-<hash of
the spec list>``) holding one file, ``trials.jsonl``: one JSON object ``{"key": ..., "row":
{...}}`` per finished trial, appended by the client as each trial finishes, flushed and fsync'ed
line by line. The key hashes the spec, the fishlab code and data (:func:`code_hash`: the package's
``.py`` sources and ``data/*.toml``) and the contents of a scaling file named by path, so a
changed model never serves stale rows (they stay in the file, unused). A re-run skips every spec
whose key is in the file; an interrupted sweep loses at most the trials in flight. Why JSON lines:
one writer (the client; a second one is refused by a lock), appends are crash-safe (a torn last
line from a crash is skipped on read and cut off before the next append), rows are small and flat,
floats round-trip exactly through ``repr`` (a cached row equals a fresh one bitwise; NaN is
written as Python's ``NaN`` token), it is readable with the standard library and any text tool,
and nothing is pickled. Parquet would add pyarrow for no gain at this size (thousands of rows of
~30 numbers).

A trial that raises is recorded with its error (and cached: it raises again on a re-run; pass
``retry_errors=True`` to run it again) and does not stop the sweep. A task whose worker dies
(killed, out of memory) is run again on another worker by the scheduler (up to dask's
``distributed.scheduler.allowed-failures``, 3), a task that fails outside the trial up to
``retries`` more times; when that is exhausted, or when it ran on a worker with other code, it
gives an error row that is not cached (a re-run tries again).
"""

from __future__ import annotations

import contextlib
import contextvars
import dataclasses
import hashlib
import importlib.util
import inspect
import json
import math
import os
import re
import sys
import time
import tomllib
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np

from fishlab.config import ParameterError, fingerprint, input_files, read_toml, results_root
from fishlab.experiment.simulation import CONTROLLERS, PLANT_MODELS, Trial, run_trial
from fishlab.metrics import EXTRA_METRIC_KEYS, HEADING_STEP_TIME, METRIC_KEYS
from fishlab.settings import ExperimentConfig, LoopOptions

__all__ = [
    "REFERENCES",
    "SCALINGS",
    "TIMING_KEYS",
    "ROW_KEYS",
    "LOOP_BASES",
    "TrialSpec",
    "bias_amplitude_cap",
    "SweepRows",
    "SweepCache",
    "run_sweep",
    "trial_row",
    "outside_tank_fraction",
    "loop_overrides",
    "grid",
    "load_sweep",
    "summarise",
    "SUMMARY_KEYS",
    "code_hash",
    "default_cache_dir",
    "local_cluster",
    "LOCAL_CLUSTER_CONFIG",
]

#: Reference names a spec accepts (functions of :mod:`fishlab.reference`, defaults from
#: ``data/experiment.toml``).
REFERENCES = {
    "paper": "paper_reference",
    "circle": "circle_reference",
    "figure_eight": "figure_eight_reference",
    "lawnmower": "lawnmower_reference",
}
#: Named scalings: ``"identified"`` (``data/scaling.toml`` as the controllers use it; ``"default"`` is
#: the same), ``"fitted"`` (every identified function as fitted), ``"unit"`` (K = 1; ``None`` is the
#: same): :func:`fishlab.experiment.simulation.resolve_scaling`. Any other string is a robot variant of
#: :data:`fishlab.scaling.VARIANTS` (its file ``data/scaling_<variant>.toml``) or a scaling file path.
SCALINGS = ("identified", "fitted", "unit")
#: Row keys that are wall-clock measurements (not reproducible; left out of determinism checks).
TIMING_KEYS = ("solve_time_s", "wall_time_s")
#: Row keys after the spec's fields, in order.
ROW_KEYS = ("key", *METRIC_KEYS, *EXTRA_METRIC_KEYS, "late_orientation_error_deg", "outside_tank",
            "wall_time_s", "error")  # fmt: skip
#: Bases of a spec's loop options (``loop={"base": ...}``): the ``[loop]`` and ``[loop_paper_literal]``
#: loops of ``data/experiment.toml`` (:meth:`LoopOptions.default`, :meth:`LoopOptions.paper_literal`).
LOOP_BASES = ("default", "paper_literal")
# the LoopOptions fields a spec's loop mapping may set
_LOOP_FIELDS = tuple(f.name for f in dataclasses.fields(LoopOptions) if f.name != "source")
# run_trial's arguments a spec sets itself, or that are not plain values (the rest of its keyword
# arguments are loop options too, passed through)
_SPEC_OWNED = ("controller", "reference", "seed", "duration", "robot", "scaling", "initial_state",
               "plant_robot", "plant_model", "gains", "camera", "config", "loop", "walls",
               "servo", "allocation")  # fmt: skip


# --- the spec of one trial ------------------------------------------------------------------------
def _frozen_items(value, what: str, numbers_only: bool) -> tuple[tuple[str, object], ...]:
    """A mapping (or pairs) as sorted ``(key, value)`` tuples; numbers as floats."""
    if isinstance(value, tuple) and all(isinstance(p, tuple) and len(p) == 2 for p in value):
        value = dict(value)
    if not isinstance(value, Mapping):
        raise ValueError(f"TrialSpec.{what} must be a mapping, got {type(value).__name__}")
    out = []
    for key, v in value.items():
        if not isinstance(key, str) or not key:
            raise ValueError(f"TrialSpec.{what}: keys must be non-empty strings, got {key!r}")
        if isinstance(v, np.generic):
            v = v.item()
        if numbers_only:
            if not isinstance(v, int | float) or isinstance(v, bool):
                raise ValueError(f"TrialSpec.{what}[{key!r}] = {v!r} must be a number")
            v = float(v)
        elif not isinstance(v, str | int | float | bool):
            raise ValueError(f"TrialSpec.{what}[{key!r}] = {v!r} must be a string, number or bool")
        out.append((key, v))
    return tuple(sorted(out))


@lru_cache(maxsize=1)
def _loop_keys() -> tuple[str, ...]:
    """The keys of a spec's loop mapping: ``base``, the :class:`LoopOptions` fields, and
    :func:`run_trial`'s other plain keyword arguments."""
    params = inspect.signature(run_trial).parameters
    return ("base", *_LOOP_FIELDS, *(name for name in params if name not in _SPEC_OWNED))


def loop_overrides(loop: LoopOptions) -> dict[str, object]:
    """A spec's ``loop`` mapping for ``loop``: the :class:`LoopOptions` fields in which it differs
    from the default loop (``[loop]``; empty for the default loop itself)."""
    if not isinstance(loop, LoopOptions):
        raise ValueError(f"loop_overrides: expected a LoopOptions, got {type(loop).__name__}")
    default = LoopOptions.default()
    return {name: getattr(loop, name) for name in _LOOP_FIELDS
            if getattr(loop, name) != getattr(default, name)}  # fmt: skip


def _loop_kwargs(loop: tuple) -> dict[str, object]:
    """A spec's loop mapping as :func:`run_trial` keyword arguments (the one place that maps it):
    ``base`` and the :class:`LoopOptions` fields give ``loop=LoopOptions``, the rest pass through."""
    rest = dict(loop)
    base = rest.pop("base", "default")
    if base not in LOOP_BASES:
        raise ValueError(f"TrialSpec.loop: base = {base!r} must be one of {LOOP_BASES}")
    changes = {k: rest.pop(k) for k in _LOOP_FIELDS if k in rest}
    if base != "default" or changes:
        options = LoopOptions.paper_literal() if base == "paper_literal" else LoopOptions.default()
        rest["loop"] = options.with_values(**changes, source=f"{options.source} with {changes}") \
            if changes else options  # fmt: skip
    return rest


@dataclass(frozen=True)
class TrialSpec:
    """One closed-loop trial of :func:`fishlab.experiment.simulation.run_trial`, as plain data.

    Frozen and hashable (mapping fields are stored as sorted ``(key, value)`` tuples; pass dicts),
    serialisable (:meth:`to_dict` / :meth:`from_dict`, :meth:`to_json`, :meth:`to_toml`), and
    complete: the trial depends on nothing else but the code and ``data/``.

    Attributes
    ----------
    controller : {"backstepping", "pid"}
    seed : int
        Seeds the initial condition and the camera noise (:func:`trial_seeds`).
    duration : float or None
        s; None: the reference's own length (the paper's 240 s).
    robot : mapping
        Overrides of the robot file (``robot_file``) for the controller's model and the plant,
        ``{"section.key": value}`` in the file's units (``_deg`` keys in degrees), e.g.
        ``{"body.added_inertia": -2.0e-3}`` (:meth:`RobotParams.with_overrides`).
    reference : {"paper", "circle", "figure_eight", "lawnmower"}
    plant_robot : mapping
        Further overrides for the simulated robot only (model mismatch), on top of ``robot``.
    gains : mapping
        Overrides of the controller's gains by field name: ``BacksteppingGains`` (``K_Xe``,
        ``K_Ye``, ``K_psie``, ``K1``..``K3``, ``zeta1``..``zeta6``, 1/s) or ``PIDGains`` (``KP1``,
        ``KI1``, ``KD1``, ``KP2``, ``KI2``, ``KD2``); validated like the gain files.
    scaling : str or None
        ``"identified"`` (``"default"``), ``"fitted"``, ``"unit"`` or None (K = 1), a robot variant name of
        :data:`fishlab.scaling.VARIANTS` (its identified scaling file), or a scaling file path (it
        must be readable by the workers; its contents are part of the cache key).
        ``"identified"`` is the chosen scaling (:func:`fishlab.scaling.choose_robot`:
        ``FISHLAB_SCALING``, else ``data/scaling.toml``), written into the spec when it is made
        (the file's path, or ``"unit"``; it stays ``"identified"`` for the shipped file). With a
        ``robot_file``, a scaling identified for another robot is refused when the spec is
        validated or run (:func:`fishlab.scaling.check_scaling_robot`) unless
        ``allow_foreign_scaling``.
    gamma0_deg : float or None
        Fin bias in deg for controller and plant. The fin must stay in the servo range with the
        robot's amplitude bound, ``gamma_0 - gamma_A,max >= angle_min_deg`` and ``gamma_0 +
        gamma_A,max <= angle_max_deg``; otherwise the spec is refused (lower the bound with the
        override ``robot = {"fin_beat.amplitude_max_deg": ...}``; :func:`bias_amplitude_cap` gives the
        largest). The identified scaling is valid at 45 deg only: other biases need
        ``scaling="unit"`` (or a scaling identified there).
    plant : {"plant", "averaged"}
        The simulated plant: the fin-resolved plant or the averaged model (``plant_model``).
    loop : mapping
        How the loop runs: ``base`` (``"default"``: ``[loop]`` of ``data/experiment.toml``, or
        ``"paper_literal"``), changes of :class:`fishlab.settings.LoopOptions` fields
        (``feedback``, ``sampling``, ``latency_s`` in s, ``walls``, ``servo_model``), and
        :func:`run_trial`'s other plain options (``measurement``, ``solver``,
        ``observer_epsilon``), e.g. ``{"walls": False, "latency_s": 0.35}``.
    allocation : mapping
        Overrides of ``data/allocation.toml`` for the backstepping allocation,
        ``{"section.key": number}``, e.g. ``{"tie_break.rel_tol": 0.05}``
        (:meth:`fishlab.control.allocation.AllocationSettings.with_overrides`); the PID has no
        allocation and ignores them.
    servo_voltage : float or None
        V, the servos' supply voltage (:meth:`fishlab.model.ServoParams.default`); None: the file's
        (``data/plant.toml``).
    robot_file : str or None
        The robot file the overrides apply to. None when the spec is made: the chosen robot
        (:func:`fishlab.scaling.choose_robot`: ``FISHLAB_ROBOT``), written into the spec as an
        absolute path; it stays None for Table I (``data/robot.toml``). Its contents are part of
        the cache key; the workers must be able to read it.
    allow_foreign_scaling : bool
        Run with a scaling file identified for another robot than ``robot_file`` (the explicit
        override; default from ``FISHLAB_ALLOW_FOREIGN_SCALING`` when the spec is made).
    """

    controller: str
    seed: int
    duration: float | None = None
    robot: tuple[tuple[str, float], ...] = field(default_factory=dict)
    reference: str = "paper"
    plant_robot: tuple[tuple[str, float], ...] = field(default_factory=dict)
    gains: tuple[tuple[str, float], ...] = field(default_factory=dict)
    scaling: str | None = "identified"
    gamma0_deg: float | None = None
    plant: str = "plant"
    loop: tuple[tuple[str, object], ...] = field(default_factory=dict)
    allocation: tuple[tuple[str, float], ...] = field(default_factory=dict)
    servo_voltage: float | None = None
    robot_file: str | None = None
    allow_foreign_scaling: bool | None = None

    def __post_init__(self):
        def put(name, value):
            object.__setattr__(self, name, value)

        _resolve_choice(self, put)

        if self.controller not in CONTROLLERS:
            raise ValueError(f"TrialSpec.controller must be one of {CONTROLLERS}, got {self.controller!r}")
        seed = self.seed.item() if isinstance(self.seed, np.integer) else self.seed
        if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
            raise ValueError(f"TrialSpec.seed must be a non-negative integer, got {self.seed!r}")
        put("seed", seed)
        for name, low in (("duration", 0.0), ("gamma0_deg", 0.0), ("servo_voltage", 0.0)):
            value = getattr(self, name)
            if value is None:
                continue
            if isinstance(value, np.generic):
                value = value.item()
            if not isinstance(value, int | float) or isinstance(value, bool) or not math.isfinite(value) \
                    or value <= low:  # fmt: skip
                raise ValueError(f"TrialSpec.{name} must be a finite number > {low:g} or None, got {value!r}")
            put(name, float(value))
        if self.gamma0_deg is not None and self.gamma0_deg >= 180.0:
            raise ValueError(f"TrialSpec.gamma0_deg must be in (0, 180) deg, got {self.gamma0_deg!r}")
        if self.reference not in REFERENCES:
            raise ValueError(f"TrialSpec.reference must be one of {tuple(REFERENCES)}, "
                             f"got {self.reference!r}")  # fmt: skip
        if self.plant not in PLANT_MODELS:
            raise ValueError(f"TrialSpec.plant must be one of {PLANT_MODELS}, got {self.plant!r}")
        scaling = self.scaling
        if scaling is None:
            scaling = "unit"
        elif isinstance(scaling, os.PathLike):
            scaling = os.fspath(scaling)
        if not isinstance(scaling, str) or not scaling:
            raise ValueError(f"TrialSpec.scaling must be a name, a file path or None, got {scaling!r}")
        put("scaling", "identified" if scaling == "default" else scaling)
        for name in ("robot", "plant_robot", "gains", "allocation"):
            put(name, _frozen_items(getattr(self, name), name, numbers_only=True))
        put("loop", _frozen_items(self.loop, "loop", numbers_only=False))
        for key, _ in self.loop:
            if key not in _loop_keys():
                raise ValueError(f"TrialSpec.loop: unknown option {key!r} (run_trial options: "
                                 f"{', '.join(_loop_keys())}; the spec's fields set the others)")  # fmt: skip

    # --- serialisation ------------------------------------------------------------------------
    def to_dict(self) -> dict:
        """Plain data (JSON-ready): the fields, mapping fields as dicts, None kept."""
        out = {}
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            out[f.name] = dict(value) if isinstance(value, tuple) else value
        return out

    @classmethod
    def from_dict(cls, data: Mapping) -> TrialSpec:
        """The inverse of :meth:`to_dict`; missing fields take their defaults, unknown keys raise.
        Nothing is chosen here (no ``FISHLAB_ROBOT``/``FISHLAB_SCALING``): ``robot_file`` None is
        ``data/robot.toml``, ``"identified"`` is ``data/scaling.toml``."""
        if not isinstance(data, Mapping):
            raise ValueError(f"TrialSpec.from_dict: expected a mapping, got {type(data).__name__}")
        names = [f.name for f in dataclasses.fields(cls)]
        unknown = [k for k in data if k not in names]
        if unknown:
            raise ValueError(f"TrialSpec: unknown field(s) {unknown} (fields: {', '.join(names)})")
        token = _EXPLICIT.set(True)  # plain data says everything: robot_file None is Table I
        try:
            return cls(**data)
        finally:
            _EXPLICIT.reset(token)

    def to_json(self) -> str:
        """Canonical JSON (sorted keys): equal specs give equal strings."""
        return json.dumps(self.to_dict(), sort_keys=True, allow_nan=False)

    @classmethod
    def from_json(cls, text: str) -> TrialSpec:
        """The inverse of :meth:`to_json`."""
        return cls.from_dict(json.loads(text))

    def to_toml(self) -> str:
        """A TOML document of the fields (None fields left out: TOML has no null; they are the
        defaults except ``scaling``, which is never None here). Read back with :meth:`from_toml`."""
        lines = []
        for name, value in self.to_dict().items():
            if value is None:
                continue
            if isinstance(value, dict):
                value = "{" + ", ".join(f"{json.dumps(k)} = {_toml_value(v)}" for k, v in value.items()) + "}"
            else:
                value = _toml_value(value)
            lines.append(f"{name} = {value}")
        return "\n".join(lines) + "\n"

    @classmethod
    def from_toml(cls, text: str) -> TrialSpec:
        """The inverse of :meth:`to_toml`."""
        return cls.from_dict(tomllib.loads(text))

    def hash(self) -> str:
        """sha256 of :meth:`to_json` (hex): the spec's identity, independent of the code."""
        return hashlib.sha256(self.to_json().encode()).hexdigest()

    # --- running ------------------------------------------------------------------------------
    def validate(self) -> TrialSpec:
        """Build the robots and gains now (they are otherwise built in the task) and check the
        scaling against ``robot_file``; returns self.

        Raises ``ParameterError``/``ValueError`` naming the override key and its bound.
        """
        robot = _robot(self.robot_file, self.robot, self.gamma0_deg)
        _check_scaling(self)
        if self.plant_robot:
            _plant_robot(robot, self.plant_robot)
        if self.gains:
            _gains(self.controller, self.gains)
        if self.allocation:
            _allocation(self.allocation)
        if self.servo_voltage is not None:
            _servo(self.servo_voltage)
        _loop_kwargs(self.loop)
        return self

    def trial_kwargs(self) -> dict:
        """The :func:`run_trial` arguments of this spec (robots, reference, scaling built)."""
        from fishlab import reference as references

        robot = _robot(self.robot_file, self.robot, self.gamma0_deg)
        _check_scaling(self)
        kwargs = {
            "controller": self.controller,
            "seed": self.seed,
            "duration": self.duration,
            "robot": robot,
            "reference": getattr(references, REFERENCES[self.reference])(),
            "scaling": _scaling(self.scaling),
            "plant_model": self.plant,
        }
        if self.plant_robot:
            kwargs["plant_robot"] = _plant_robot(robot, self.plant_robot)
        if self.gains:
            kwargs["gains"] = _gains(self.controller, self.gains)
        if self.allocation:
            kwargs["allocation"] = _allocation(self.allocation)
        if self.servo_voltage is not None:
            kwargs["servo"] = _servo(self.servo_voltage)
        kwargs.update(_loop_kwargs(self.loop))
        return kwargs

    def run(self) -> Trial:
        """Run the trial in this process."""
        return run_trial(**self.trial_kwargs())


# what "chosen" means for a spec: written into it when it is made (never read on a worker)
_EXPLICIT = contextvars.ContextVar("fishlab_sweep_explicit_specs", default=False)


def _resolve_choice(spec: TrialSpec, put) -> None:
    """Write the chosen robot file, scaling and override (:func:`fishlab.scaling.choose_robot`)
    into a spec being made; a spec rebuilt from its dict on a worker keeps what it says."""
    if spec.robot_file is not None:
        if isinstance(spec.robot_file, os.PathLike):
            put("robot_file", os.fspath(spec.robot_file))
        if not isinstance(spec.robot_file, str) or not spec.robot_file:
            raise ValueError(f"TrialSpec.robot_file must be a file path or None, got {spec.robot_file!r}")
    if spec.allow_foreign_scaling is not None and not isinstance(spec.allow_foreign_scaling, bool):
        raise ValueError(f"TrialSpec.allow_foreign_scaling must be a bool, "
                         f"got {spec.allow_foreign_scaling!r}")
    if _EXPLICIT.get():
        if spec.allow_foreign_scaling is None:
            put("allow_foreign_scaling", False)
        return
    from fishlab.scaling import choose_robot

    choice = choose_robot()
    if spec.robot_file is None and not choice.is_table_i:
        put("robot_file", str(choice.robot_file))
    if spec.scaling in ("identified", "default") and not choice.is_default:
        if not (choice.is_table_i and choice.scaling_file is not None
                and choice.scaling_file == _shipped_scaling()):  # fmt: skip
            put("scaling", choice.scaling_name())
    if spec.allow_foreign_scaling is None:
        put("allow_foreign_scaling", choice.allow_foreign)


@lru_cache(maxsize=1)
def _shipped_scaling() -> Path:
    from fishlab.scaling import SCALING_FILE

    return SCALING_FILE.resolve()


def bias_amplitude_cap(robot, gamma0_deg: float) -> float:
    """The largest amplitude bound in deg that keeps a fin of bias ``gamma0_deg`` (deg) in the
    servo range: ``min(gamma_A,max, gamma_0 - angle_min, angle_max - gamma_0)``."""
    return min(math.degrees(robot.amplitude_max), gamma0_deg - math.degrees(robot.servo_min),
               math.degrees(robot.servo_max) - gamma0_deg)  # fmt: skip


# the immutable parts of a trial, built once per process for each distinct spec value
@lru_cache(maxsize=256)
def _robot(robot_file: str | None, overrides: tuple, gamma0_deg: float | None):
    from fishlab.params import RobotParams

    base = RobotParams.paper() if robot_file is None else RobotParams.from_toml(robot_file)
    robot = base.with_overrides(dict(overrides))
    if gamma0_deg is not None:
        g = math.radians(gamma0_deg)
        lo, hi = g - robot.amplitude_max, g + robot.amplitude_max
        if lo < robot.servo_min - 1e-12 or hi > robot.servo_max + 1e-12:
            cap = bias_amplitude_cap(robot, gamma0_deg)
            fix = (f"lower the bound with robot = {{\"fin_beat.amplitude_max_deg\" = {cap:g}}}" if cap > 0
                   else "no amplitude fits")  # fmt: skip
            raise ParameterError(
                f"TrialSpec.gamma0_deg = {gamma0_deg:g} deg with [fin_beat] amplitude_max_deg = "
                f"{math.degrees(robot.amplitude_max):g} deg sweeps the fin over [{math.degrees(lo):g}, "
                f"{math.degrees(hi):g}] deg, outside the servo range [angle_min_deg, angle_max_deg] = "
                f"[{math.degrees(robot.servo_min):g}, {math.degrees(robot.servo_max):g}] deg of "
                f"{robot.source}; {fix}"
            )
        robot = robot.with_values(gamma0=g)
    return robot


def _check_scaling(spec: TrialSpec) -> None:
    """With a ``robot_file``: the spec's scaling file must be identified for it (or the override)."""
    if spec.robot_file is None or spec.scaling == "unit":
        return
    from fishlab.scaling import SCALING_FILE, VARIANTS, check_scaling_robot, variant_scaling_file

    if spec.scaling == "identified":
        path = SCALING_FILE
    elif spec.scaling in VARIANTS:
        path = variant_scaling_file(spec.scaling)
    else:
        path = Path(spec.scaling)
        if not path.is_file():
            return  # _scaling names the bad value
    check_scaling_robot(path, spec.robot_file, bool(spec.allow_foreign_scaling))


@lru_cache(maxsize=256)
def _plant_robot(robot, overrides: tuple):
    return robot.with_overrides(dict(overrides))


@lru_cache(maxsize=64)
def _allocation(overrides: tuple):
    from fishlab.control.allocation import AllocationSettings

    return AllocationSettings.default().with_overrides(dict(overrides))


@lru_cache(maxsize=16)
def _servo(volts: float):
    from fishlab.model import ServoParams

    return ServoParams.default(supply_voltage=volts)


def _toml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return json.dumps(value)  # a TOML basic string
    return repr(value)  # int, or float in Python's shortest round-trip form (valid TOML)


@lru_cache(maxsize=64)
def _scaling(name: str):
    """``run_trial``'s ``scaling`` argument for a spec's scaling name: ``"unit"``, or the scaling
    object itself (so that a worker's own ``FISHLAB_SCALING`` never enters; ``"identified"`` is the
    shipped ``data/scaling.toml`` here, the chosen one having been written into the spec)."""
    from fishlab.scaling import SCALING_FILE, VARIANTS, controller_scaling, variant_scaling_file

    if name == "unit":
        return name
    if name == "identified":
        return controller_scaling(SCALING_FILE)
    if name == "fitted":  # every function of the shipped data/scaling.toml as fitted (run_trial's own)
        return name
    if name in VARIANTS:
        return controller_scaling(variant_scaling_file(name))
    path = Path(name)
    if not path.is_file():
        raise ValueError(f"scaling {name!r} is neither {SCALINGS}, a robot variant {sorted(VARIANTS)}, "
                         "nor a scaling file")  # fmt: skip
    return controller_scaling(path)


@lru_cache(maxsize=256)
def _gains(controller: str, overrides: tuple):
    from fishlab import control

    base = control.BacksteppingGains.paper() if controller == "backstepping" else control.PIDGains.paper()
    names = [f.name for f in dataclasses.fields(base) if f.name != "source"]
    for key, _ in overrides:
        if key not in names:
            raise ParameterError(f"gains override {key!r}: {type(base).__name__} has the fields "
                                 f"{', '.join(names)}")  # fmt: skip
    source = f"{base.source} with overrides {{{', '.join(k for k, _ in overrides)}}}"
    return dataclasses.replace(base, **dict(overrides), source=source)


# --- rows ------------------------------------------------------------------------------------
def trial_row(spec: TrialSpec, trial: Trial, key: str = "", wall_time: float | None = None) -> dict:
    """The row of a finished trial (see the module docstring)."""
    values = {k: float(v) for k, v in trial.metrics().items()}
    values["late_orientation_error_deg"] = trial.orientation_error_after_deg(HEADING_STEP_TIME)
    values["outside_tank"] = outside_tank_fraction(trial)
    wall = trial.wall_time if wall_time is None else wall_time
    return spec.to_dict() | {"key": key} | values | {"wall_time_s": float(wall), "error": None}


def outside_tank_fraction(trial: Trial, config: ExperimentConfig | None = None) -> float:
    """The fraction of ``trial``'s frames with the robot's centre outside the tank
    (``[0, L] x [0, W]``, ``data/camera.toml`` [tank]); 0 with walls."""
    cfg = ExperimentConfig.default() if config is None else config
    X, Y = trial.state[:, 0], trial.state[:, 1]
    return float(np.mean((X < 0) | (X > cfg.tank_length) | (Y < 0) | (Y > cfg.tank_width)))


def _error_row(spec: TrialSpec, key: str, error: str, wall_time: float) -> dict:
    nan = dict.fromkeys(ROW_KEYS[1:-2], math.nan)
    return spec.to_dict() | {"key": key} | nan | {"wall_time_s": float(wall_time), "error": error}


# --- the code the results depend on ----------------------------------------------------------
def code_hash() -> str:
    """sha256 (hex) of the fishlab package's ``.py`` sources and ``data/*.toml``: the code and
    data every trial depends on (paths and contents; ``__pycache__`` and results excluded), the
    fingerprint of :func:`fishlab.config.input_files` ``("code")``."""
    return fingerprint(input_files("code"))


@lru_cache(maxsize=1)
def _worker_code_hash() -> str:
    # once per process: the code a process imported is the code on disk when it first ran a task
    return code_hash()


def _entry_key(spec: TrialSpec, code: str) -> str:
    """The cache key of ``spec``: its hash, the code hash, and a scaling file's contents."""
    h = hashlib.sha256(spec.to_json().encode() + b"\0" + code.encode())
    if spec.scaling not in SCALINGS and Path(spec.scaling).is_file():
        h.update(b"\0" + Path(spec.scaling).read_bytes())
    if spec.robot_file is not None and Path(spec.robot_file).is_file():
        h.update(b"\0robot\0" + Path(spec.robot_file).read_bytes())
    return h.hexdigest()[:32]


def _task(payload: dict) -> dict:
    """One trial on a worker: ``{"row": row, "cacheable": bool}`` (never raises for the trial)."""
    start = time.perf_counter()
    spec = TrialSpec.from_dict(payload["spec"])  # as the client made it: no choice of this worker's
    key = payload["key"]
    here = _worker_code_hash()
    if here != payload["code"]:
        error = (f"RuntimeError: this worker runs other fishlab code or data (hash {here[:12]}, "
                 f"client {payload['code'][:12]}): install the same version on every worker")  # fmt: skip
        return {"row": _error_row(spec, key, error, time.perf_counter() - start), "cacheable": False}
    try:
        trial = spec.run()
        row = trial_row(spec, trial, key, time.perf_counter() - start)
    except Exception as exc:  # a trial that raises is a result: recorded, the sweep goes on
        row = _error_row(spec, key, f"{type(exc).__name__}: {exc}", time.perf_counter() - start)
    return {"row": row, "cacheable": True}


# --- the cache -------------------------------------------------------------------------------
def default_cache_dir(name: str) -> Path:
    """``<results>/sweeps/<name>``, ``<results>`` being :func:`fishlab.config.results_root`
    (``$FISHLAB_RESULTS``, else the checkout's ``results/``)."""
    return results_root() / "sweeps" / name


#: A cache key as :meth:`SweepCache.append` writes it at the start of a line (hex digest).
_KEY_IN_LINE = re.compile(rb'^\{"key": "([0-9a-f]{16,64})"')


class SweepCache:
    """The append-only ``trials.jsonl`` of a sweep folder (see the module docstring).

    ``rows``: ``{key: row}`` read at opening (a torn last line is skipped, and cut off before the
    first append); :meth:`append` writes one row and fsyncs it. One writer at a time: opening a
    folder another process writes raises ``RuntimeError`` (POSIX ``flock``).

    ``skipped``: damaged lines (not JSON, not a ``{"key", "row"}`` object, or torn) left out at
    opening; ``damaged_keys``: the cache keys still legible in them (a torn line usually keeps
    its key), so that :func:`run_sweep` can say how many of its trials run again because their
    line was damaged.
    """

    FILE = "trials.jsonl"

    def __init__(self, folder):
        self.folder = Path(folder)
        self.path = self.folder / self.FILE
        self.folder.mkdir(parents=True, exist_ok=True)
        self._fh = open(self.path, "a+b")  # held open (and locked) until close()
        try:
            import fcntl

            fcntl.flock(self._fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except ImportError:  # not POSIX: no lock
            pass
        except OSError:
            self._fh.close()
            raise RuntimeError(f"{self.path}: another sweep is writing this cache") from None
        self._fh.seek(0)
        data = self._fh.read()
        self.rows: dict[str, dict] = {}
        self.skipped = 0
        self.damaged_keys: set[str] = set()
        end = data.rfind(b"\n") + 1  # complete lines end with a newline
        for line in data[:end].splitlines():
            try:
                entry = json.loads(line)
                self.rows[entry["key"]] = entry["row"]
            except (ValueError, KeyError, TypeError):
                self._damaged(line)
        if end < len(data):  # a torn last line (a crash mid-write): skipped, cut off
            self._damaged(data[end:])
            self._fh.truncate(end)
        self._fh.seek(0, os.SEEK_END)

    def _damaged(self, line: bytes) -> None:
        self.skipped += 1
        found = _KEY_IN_LINE.search(line)
        if found:
            self.damaged_keys.add(found.group(1).decode("ascii"))

    def append(self, key: str, row: dict) -> None:
        """Write ``row`` under ``key`` (one line, flushed and fsync'ed)."""
        line = json.dumps({"key": key, "row": row}, allow_nan=True) + "\n"
        self._fh.write(line.encode())
        self._fh.flush()
        os.fsync(self._fh.fileno())
        self.rows[key] = row

    def close(self) -> None:
        """Release the file (and its lock)."""
        self._fh.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


# --- running a sweep -----------------------------------------------------------------------------
class SweepRows(list):
    """The rows of :func:`run_sweep` (a list, one dict per spec in input order), with
    ``executed`` (trials run now), ``cached`` (rows served from the cache), ``cache_dir`` (the
    folder, or None), ``name``, ``damaged_lines`` (lines of the cache file that could not be
    read and were skipped, :attr:`SweepCache.skipped`) and ``rerun_damaged`` (trials of this
    sweep run again because their cached line was damaged; counted when the line still shows
    its key, so at most ``damaged_lines``)."""

    def __init__(self, rows, executed: int, cached: int, cache_dir: Path | None, name: str,
                 damaged_lines: int = 0, rerun_damaged: int = 0):  # fmt: skip
        super().__init__(rows)
        self.executed, self.cached, self.cache_dir, self.name = executed, cached, cache_dir, name
        self.damaged_lines, self.rerun_damaged = damaged_lines, rerun_damaged


def _sweep_name(specs: list[TrialSpec]) -> str:
    h = hashlib.sha256("\n".join(s.to_json() for s in specs).encode())
    return f"sweep-{h.hexdigest()[:12]}"


def _say(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


def _dashboard_address() -> str:
    """dask's default dashboard port 8787 when it is free, else any free port (dask would warn and
    fall back itself, but leaks the socket it tried)."""
    import socket

    with socket.socket() as probe:
        try:
            probe.bind(("", 8787))
        except OSError:
            return ":0"
    return ":8787"


#: The dask settings of :func:`local_cluster`. No task queuing on the scheduler (each worker holds
#: its next trials, so no round trip to the scheduler between two trials; trials are independent
#: and small in memory, the case queuing is not for), and fewer periodic callbacks: a trial runs
#: in a thread of its worker, beside the worker's event loop, and every wake-up of that loop (or
#: of the statistical profiler's thread) takes the GIL from the trial. With dask's defaults an
#: idle worker used 3.3-3.6 % of a core and a trial beside an idle cluster took 0.185 s against
#: 0.169 s without one; with these 0.4 % and 0.166 s (2-core machine, 120 s trials). What they
#: cost: the dashboard's Profile page stays empty, its system plots update every 5 s, the "event
#: loop unresponsive" check runs every 1 s, and a worker checks its memory limit every 1 s.
LOCAL_CLUSTER_CONFIG = {
    "distributed.scheduler.worker-saturation": math.inf,
    "distributed.worker.profile.enabled": False,  # a 10 ms stack sampler per worker
    "distributed.admin.tick.interval": "1s",  # default 20 ms
    "distributed.admin.system-monitor.interval": "5s",  # default 500 ms
    "distributed.worker.memory.monitor-interval": "1s",  # default 100 ms
}


def local_cluster(n_workers: int | None = None, **kwargs):
    """The :class:`distributed.LocalCluster` of ``run_sweep(scheduler=None)``: ``n_workers``
    single-threaded worker processes (default one per core), the dashboard on port 8787 when it
    is free (else any free port), and the settings of :data:`LOCAL_CLUSTER_CONFIG` (no task
    queuing, fewer periodic callbacks on the workers). ``kwargs`` go to ``LocalCluster``. Close
    it when done (a context manager)."""
    import dask
    import distributed

    if n_workers is None:
        n_workers = os.cpu_count() or 1
    options = {"n_workers": n_workers, "threads_per_worker": 1, "processes": True,
               "dashboard_address": _dashboard_address()}  # fmt: skip
    with dask.config.set(LOCAL_CLUSTER_CONFIG):
        try:
            return distributed.LocalCluster(**(options | kwargs))
        except RuntimeError as exc:
            # another program took port 8787 between the probe and the start: any free port
            took = options["dashboard_address"] == ":8787" and "in use" in str(exc)
            if "dashboard_address" in kwargs or not took:
                raise
            return distributed.LocalCluster(**(options | {"dashboard_address": ":0"} | kwargs))


@contextlib.contextmanager
def _client(scheduler, n_tasks: int, progress: bool):
    """A ``distributed.Client`` for ``scheduler`` (None: a local cluster it closes afterwards)."""
    import distributed

    if isinstance(scheduler, distributed.Client):
        yield scheduler
        return
    if isinstance(scheduler, str):
        with distributed.Client(scheduler) as client:
            yield client
        return
    n_workers = max(1, min(os.cpu_count() or 1, n_tasks))
    with local_cluster(n_workers) as cluster, distributed.Client(cluster) as client:
        if progress:
            note = "" if importlib.util.find_spec("bokeh") else " (serving it needs bokeh>=3.1)"
            _say(f"local dask cluster: {n_workers} worker processes; dashboard {client.dashboard_link}{note}")
        yield client


def run_sweep(specs: Iterable[TrialSpec], scheduler=None, cache=None, progress: bool = True, *,
              name: str | None = None, retries: int = 2,
              retry_errors: bool = False) -> SweepRows:  # fmt: skip
    """Run every trial of ``specs`` (skipping those already in the cache); one row per spec.

    Parameters
    ----------
    specs : iterable of TrialSpec
        Duplicates run once.
    scheduler : None, "serial", str or distributed.Client
        None: a local cluster, one single-threaded worker process per core (no more than there
        are trials to run; started only when there is work, closed afterwards);
        ``"tcp://host:port"``: that scheduler; a Client: its cluster; ``"serial"``: in this
        process.
    cache : None, False, str or Path
        The cache folder; None: :func:`default_cache_dir` of ``name``; False: no cache.
    progress : bool
        A tqdm bar (and the dashboard link of a local cluster, on stderr).
    name : str, optional
        The sweep's name (default ``sweep-<hash of the spec list>``).
    retries : int
        dask ``retries`` of a task that fails outside the trial (a worker that dies is handled by
        the scheduler, see the module docstring).
    retry_errors : bool
        Run again the cached trials that raised.

    Returns
    -------
    SweepRows
        A list of row dicts (module docstring) in the order of ``specs``, with ``executed``,
        ``cached``, ``cache_dir``, ``name``, ``damaged_lines`` (unreadable lines of the cache
        file, skipped) and ``rerun_damaged`` (trials run again because their line was damaged).
    """
    specs = list(specs)
    for i, spec in enumerate(specs):
        if not isinstance(spec, TrialSpec):
            raise ValueError(f"run_sweep: specs[{i}] is a {type(spec).__name__}, expected a TrialSpec")
    if not (scheduler is None or isinstance(scheduler, str) or hasattr(scheduler, "submit")):
        raise ValueError(f"run_sweep: scheduler must be None, 'serial', an address or a distributed.Client, "
                         f"got {scheduler!r}")  # fmt: skip
    name = _sweep_name(specs) if name is None else str(name)
    code = code_hash()
    keys = [_entry_key(s, code) for s in specs]
    folder = None if cache is False else (default_cache_dir(name) if cache is None else Path(cache))
    store = SweepCache(folder) if folder is not None else None
    done: dict[str, dict] = {}
    try:
        if store is not None:
            done = {k: r for k, r in store.rows.items() if not (retry_errors and r.get("error"))}
        todo = {}  # key -> spec, unique, in input order
        for key, spec in zip(keys, specs, strict=True):
            if key not in done:
                todo.setdefault(key, spec)
        n_unique = len(set(keys))
        bar = None
        if progress:
            from tqdm.auto import tqdm

            bar = tqdm(total=n_unique, initial=n_unique - len(todo), desc=f"sweep {name}", unit="trial")

        def finished(result: dict) -> None:
            row = result["row"]
            done[row["key"]] = row
            if store is not None and result["cacheable"]:
                store.append(row["key"], row)
            if bar is not None:
                bar.update()
                if bar.n >= bar.total:
                    bar.close()  # before a local cluster shuts down

        payloads = [{"spec": s.to_dict(), "key": k, "code": code} for k, s in todo.items()]
        try:
            if payloads and scheduler == "serial":
                for p in payloads:
                    finished(_task(p))
            elif payloads:
                _run_distributed(payloads, scheduler, retries, progress, finished)
        finally:
            if bar is not None:
                bar.close()
    finally:
        if store is not None:
            store.close()
    rows = [dict(done[k]) for k in keys]
    damaged = store.skipped if store is not None else 0
    rerun = len(store.damaged_keys & set(todo)) if store is not None else 0
    return SweepRows(rows, executed=len(payloads), cached=len(set(keys)) - len(payloads), cache_dir=folder,
                     name=name, damaged_lines=damaged, rerun_damaged=rerun)  # fmt: skip


def _run_distributed(payloads, scheduler, retries, progress, finished, task=None) -> None:
    """Map ``task`` (default :func:`_task`) over ``payloads`` on ``scheduler``'s cluster and hand
    each result to ``finished`` as it arrives."""
    import distributed

    with _client(scheduler, len(payloads), progress) as client:
        futures = client.map(task or _task, payloads, key=[f"fishlab-trial-{p['key']}" for p in payloads],
                             retries=retries, pure=False)  # fmt: skip
        by_key = {f.key: p for f, p in zip(futures, payloads, strict=True)}
        try:
            for future in distributed.as_completed(futures):
                try:
                    finished(future.result())
                except Exception as exc:  # the worker died (retries exhausted) or the task was lost
                    p = by_key[future.key]
                    spec = TrialSpec.from_dict(p["spec"])
                    finished({"row": _error_row(spec, p["key"], f"{type(exc).__name__}: {exc}", math.nan),
                              "cacheable": False})  # fmt: skip
                future.release()
        except BaseException:
            client.cancel(futures)
            raise


# --- grids and sweep files -------------------------------------------------------------------------
_MAPPING_FIELDS = ("robot", "plant_robot", "gains", "loop", "allocation")
_SCALAR_FIELDS = ("duration", "reference", "scaling", "gamma0_deg", "plant", "servo_voltage", "robot_file")


def grid(controllers, seeds, axes: Mapping[str, Iterable] | None = None, **fixed) -> list[TrialSpec]:
    """The specs of a grid: every combination of ``axes`` x ``seeds`` x ``controllers``.

    ``axes``: ``{name: values}``, a name being a scalar field (``duration``, ``reference``,
    ``scaling``, ``gamma0_deg``, ``plant``) or one entry of a mapping field, ``"robot.body.drag_coef"``,
    ``"plant_robot.fin.normal_force_coef"``, ``"gains.K_Xe"``, ``"loop.measurement"``. ``fixed``:
    the other :class:`TrialSpec` fields, the same for every trial. Order: the first axis slowest,
    then the seeds, the controllers fastest (a seed's trials of both controllers are adjacent).
    """
    axes = dict(axes or {})
    for bad in ("controller", "seed"):
        if bad in fixed or bad in axes:
            raise ValueError(f"grid: {bad!r} is given by the controllers and seeds arguments")
    names, values = list(axes), []
    for axis in names:
        head, _, tail = axis.partition(".")
        if not ((axis in _SCALAR_FIELDS) or (head in _MAPPING_FIELDS and tail)):
            raise ValueError(f"grid: unknown axis {axis!r} (a field of {_SCALAR_FIELDS} or "
                             f"'<{'|'.join(_MAPPING_FIELDS)}>.<key>')")  # fmt: skip
        if head in _MAPPING_FIELDS and tail in dict(fixed.get(head) or {}):
            raise ValueError(f"grid: axis {axis!r} is also set as a fixed value")
        if axis in fixed:
            raise ValueError(f"grid: axis {axis!r} is also set as a fixed value")
        vals = list(axes[axis])
        if not vals:
            raise ValueError(f"grid: axis {axis!r} has no values")
        values.append(vals)
    controllers = [controllers] if isinstance(controllers, str) else list(controllers)
    seeds = list(seeds)
    if not controllers or not seeds:
        raise ValueError("grid: need at least one controller and one seed")
    specs = []
    for point in _product(values):
        fields_ = dict(fixed)
        for axis, value in zip(names, point, strict=True):
            head, _, tail = axis.partition(".")
            if head in _MAPPING_FIELDS and tail:
                fields_[head] = dict(fields_.get(head) or {}) | {tail: value}
            else:
                fields_[axis] = value
        for seed in seeds:
            for controller in controllers:
                specs.append(TrialSpec(controller=controller, seed=seed, **fields_))
    return specs


def _product(values: list[list]):
    if not values:
        yield ()
        return
    for head in values[0]:
        for rest in _product(values[1:]):
            yield (head, *rest)


_SWEEP_KEYS = {"name": str, "controllers": list, "seeds": list, "duration": float, "reference": str,
               "scaling": str, "gamma0_deg": float, "plant": str, "robot": dict, "plant_robot": dict,
               "gains": dict, "loop": dict, "allocation": dict, "servo_voltage": float, "robot_file": str,
               "allow_foreign_scaling": bool}  # fmt: skip


def load_sweep(path) -> tuple[str, list[TrialSpec]]:
    """``(name, specs)`` of a sweep file (see ``data/sweeps/example.toml``), validated strictly.

    Sections: ``[sweep]`` with ``controllers`` and ``seeds`` (lists, required), ``name`` (default:
    the file's stem) and any fixed :class:`TrialSpec` field (``duration``, ``reference``,
    ``scaling``, ``gamma0_deg``, ``plant``, ``servo_voltage``, and the tables ``robot``,
    ``plant_robot``, ``gains``, ``loop``, ``allocation``); ``[axes]`` (optional): ``name =
    [values]`` as in :func:`grid`. The specs are :func:`grid`'s.

    Raises
    ------
    ParameterError
        One, naming the file (and the key): the file missing, a folder, not UTF-8, over 1 MiB,
        not TOML, nested too deeply, a number that is not finite or too large
        (:func:`fishlab.config.read_toml`); unknown sections or keys, wrong types, invalid values.
    """
    path = Path(path)
    raw = read_toml(path)  # the hardened reader: size cap, UTF-8, nesting, finite numbers
    for section in raw:
        if section not in ("sweep", "axes"):
            raise ParameterError(f"{path}: unknown section [{section}] (expected [sweep] and [axes])")
    if "sweep" not in raw:
        raise ParameterError(f"{path}: missing section [sweep]")
    sweep, axes = raw["sweep"], raw.get("axes", {})
    for key, value in sweep.items():
        kind = _SWEEP_KEYS.get(key)
        if kind is None:
            raise ParameterError(f"{path}: [sweep] unknown key '{key}' "
                                 f"(expected one of {sorted(_SWEEP_KEYS)})")  # fmt: skip
        ok = isinstance(value, int | float) and not isinstance(value, bool) if kind is float \
            else isinstance(value, kind)  # fmt: skip
        if not ok:
            raise ParameterError(f"{path}: [sweep] {key} = {value!r} has type {type(value).__name__}, "
                                 f"expected {'a number' if kind is float else kind.__name__}")  # fmt: skip
    for key in ("controllers", "seeds"):
        if key not in sweep:
            raise ParameterError(f"{path}: [sweep] missing key '{key}'")
    for key, value in axes.items():
        if not isinstance(value, list):
            raise ParameterError(f"{path}: [axes] {key} = {value!r} must be a list of values")
    fixed = {k: v for k, v in sweep.items() if k not in ("name", "controllers", "seeds")}
    try:
        specs = [spec.validate() for spec in grid(sweep["controllers"], sweep["seeds"], axes, **fixed)]
    except ValueError as exc:
        raise ParameterError(f"{path}: {exc}") from None
    return str(sweep.get("name", path.stem)), specs


# --- summaries ---------------------------------------------------------------------------------
SUMMARY_KEYS = ("position_error_m", "orientation_error_deg", "steady_state_orientation_error_deg", "effort",
                "fins_at_bound_fraction", "wall_contact_s", "wall_time_s")  # fmt: skip


def summarise(rows: list[dict]) -> list[dict]:
    """Rows grouped by everything but the seed: ``{spec fields but seed..., "trials", "errors",
    metric means over the trials without error}`` (means of :data:`SUMMARY_KEYS`), in first-seen
    order."""
    spec_fields = [f.name for f in dataclasses.fields(TrialSpec) if f.name != "seed"]
    groups: dict[str, list[dict]] = {}
    for row in rows:
        group = json.dumps({k: row[k] for k in spec_fields}, sort_keys=True)
        groups.setdefault(group, []).append(row)
    out = []
    for members in groups.values():
        ok = [r for r in members if not r.get("error")]
        entry = {k: members[0][k] for k in spec_fields} | {"trials": len(members),
                                                            "errors": len(members) - len(ok)}  # fmt: skip
        for key in SUMMARY_KEYS:
            entry[key] = float(np.mean([r[key] for r in ok])) if ok else math.nan
        out.append(entry)
    return out
