"""The simulated experiment's settings (section IV-B), one source: ``data/experiment.toml``.

:meth:`ExperimentConfig.default` loads and validates the file (once, cached) into a frozen
:class:`ExperimentConfig` (SI units, radians); :meth:`ExperimentConfig.from_toml` loads another file
laid out like it. (Convention of every settings class: ``.paper()`` for what the paper gives,
``.default()`` for the project's own settings files.) The reference trajectories
(:mod:`fishlab.reference`) and the closed-loop simulator (:mod:`fishlab.experiment.simulation`)
read every number they need from it. :class:`LoopOptions` is how the closed loop is run (what the
controllers see, when they sample, the latency, walls and servos: docs/design.md, decisions 7 and
9); the file holds the default (``[loop]``) and the earlier loop (``[loop_paper_literal]``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from functools import lru_cache
from pathlib import Path

from fishlab.config import Bound, check_bounds, read_toml_strict, schema_keys
from fishlab.params import ParameterError, data_path

__all__ = ["ExperimentConfig", "LoopOptions", "PipelineLatency", "ClaimsSettings", "FEEDBACK_MODES",
           "SAMPLING_MODES", "COMMAND_EFFECTS", "experiment_config", "PAPER_SEGMENT_COUNT"]  # fmt: skip

#: What the controllers are given (:class:`LoopOptions` ``feedback``).
FEEDBACK_MODES = ("beat_average", "beat_average_velocity", "instantaneous")
#: Where in the fin beat the controller samples (:class:`LoopOptions` ``sampling``).
SAMPLING_MODES = ("beat_start", "mid_beat")
#: When a command that has reached the robot takes effect (:class:`LoopOptions` ``command_effect``).
COMMAND_EFFECTS = ("on_arrival", "next_beat")
# latency: a number of seconds or "pipeline" (checked in ExperimentConfig.from_toml)
_LOOP_KEYS = {"feedback": str, "sampling": str, "latency": object, "command_effect": str, "walls": bool,
              "servo_model": bool}  # fmt: skip
_LOOP_SECTIONS = {"default": "loop", "paper_literal": "loop_paper_literal"}


@dataclass(frozen=True)
class LoopOptions:
    """How a closed-loop trial runs (docs/design.md, decisions 7 and 9). Frozen and hashable.

    Attributes
    ----------
    feedback : {"beat_average", "beat_average_velocity", "instantaneous"}
        ``"beat_average"``: the controllers get the observer's estimates averaged over the last
        ``T_p`` seconds (the last completed beat when sampling at beat starts), the pose advanced
        from the window's mean time to the sample with the averaged velocities: the state of the
        averaged model (10) and the error model (18) the backstepping design uses.
        ``"beat_average_velocity"``: the averaged velocities with the pose estimate at the sample.
        ``"instantaneous"``: the observer's estimate at the sample.
    sampling : {"beat_start", "mid_beat"}
        Where the control samples ``t_k = k t_s`` sit in the robot's fin beats: beats start at
        ``t_k`` (``"beat_start"``, requires ``t_s`` a whole number of beat periods) or half a beat
        after it (``"mid_beat"``).
    latency_s : float
        s, ``0 <= latency_s < t_s``: a command computed at ``t_k`` reaches the robot at
        ``t_k + latency_s``. The default loop's is the sum of the pipeline's parts
        (:class:`PipelineLatency`, ``[pipeline_latency]``).
    walls : bool
        The plant's tank walls (:class:`fishlab.model.WallParams`).
    servo_model : bool
        The plant's rate-limited servos (:class:`fishlab.model.ServoParams`).
    command_effect : {"on_arrival", "next_beat"}
        When a command that has reached the robot takes effect. ``"on_arrival"`` (default): the
        fin beat restarts at phase 0 on receipt and runs back to back until the next command, as
        the firmware does (``firmware/``, :mod:`fishlab.hardware.emulator`); needs ``sampling =
        "beat_start"`` (the beats then start ``latency_s`` after the samples). ``"next_beat"``: at
        the first beat start at or after its arrival on the robot's running beat grid (the
        earlier loop's rule: any latency in ``(0, T_p)`` is then a one-beat delay).
    source : str
        Where the values came from (error messages; not part of equality or the hash).
    """

    feedback: str
    sampling: str
    latency_s: float
    walls: bool
    servo_model: bool
    command_effect: str = "on_arrival"
    source: str = field(default="<LoopOptions>", compare=False)

    def __post_init__(self):
        def fail(name, value, bound):
            key = "latency" if name == "latency_s" else name
            raise ParameterError(f"{self.source}: {key} = {value!r} {bound}")

        if self.feedback not in FEEDBACK_MODES:
            fail("feedback", self.feedback, f"must be one of {FEEDBACK_MODES}")
        if self.sampling not in SAMPLING_MODES:
            fail("sampling", self.sampling, f"must be one of {SAMPLING_MODES}")
        lat = self.latency_s
        if isinstance(lat, bool) or not (isinstance(lat, int | float) and math.isfinite(lat) and lat >= 0):
            fail("latency_s", lat, "must be a finite number of seconds >= 0")
        for name in ("walls", "servo_model"):
            if not isinstance(getattr(self, name), bool):
                fail(name, getattr(self, name), "must be true or false")
        if self.command_effect not in COMMAND_EFFECTS:
            fail("command_effect", self.command_effect, f"must be one of {COMMAND_EFFECTS}")
        if self.command_effect == "on_arrival" and self.sampling != "beat_start":
            fail("command_effect", self.command_effect,
                 f"needs sampling = 'beat_start' (got {self.sampling!r}): a beat that restarts when its "
                 "command arrives starts latency after the sample; use command_effect = 'next_beat'")
        object.__setattr__(self, "latency_s", float(lat))

    @classmethod
    def default(cls) -> LoopOptions:
        """The default loop: ``[loop]`` of ``data/experiment.toml``."""
        return ExperimentConfig.default().loop

    @classmethod
    def paper_literal(cls) -> LoopOptions:
        """The earlier loop (instantaneous estimates, mid-beat samples, 0.35 s latency taking
        effect at the next beat start, no walls, no servos): ``[loop_paper_literal]`` of
        ``data/experiment.toml``."""
        return ExperimentConfig.default().loop_paper_literal

    def with_values(self, **changes) -> LoopOptions:
        """A copy with some fields changed (validated again)."""
        return replace(self, **changes)

    def check_timing(self, control_period: float, beat_period: float) -> None:
        """Raise ``ParameterError`` unless ``latency_s < t_s`` and, when sampling at beat starts,
        ``t_s`` (s) is a whole number of beat periods ``T_p`` (s)."""
        if not self.latency_s < control_period:
            raise ParameterError(f"{self.source}: latency = {self.latency_s!r} s must be < the control "
                                 f"period t_s = {control_period!r} s")  # fmt: skip
        ratio = control_period / beat_period
        if self.sampling == "beat_start" and abs(ratio - round(ratio)) > 1e-9:
            raise ParameterError(f"{self.source}: sampling = 'beat_start' needs t_s = {control_period!r} s "
                                 f"to be a whole number of beat periods T_p = {beat_period!r} s")

    def label(self) -> str:
        """A short description, e.g. ``"beat_average, beat_start, latency 0.089 s on arrival, walls,
        servos"``."""
        effect = "on arrival" if self.command_effect == "on_arrival" else "at the next beat"
        parts = [self.feedback, self.sampling, f"latency {self.latency_s:.3g} s {effect}",
                 "walls" if self.walls else "no walls", "servos" if self.servo_model else "eq. (9) fins"]
        return ", ".join(parts)


_PIPELINE_KEYS = ("camera", "tracking", "compute", "command_frame_bytes", "baud",
                  "packetization_chars", "air")  # fmt: skip
_PIPELINE_BOUNDS = {
    "camera": Bound(0, 0.5, "s"), "tracking": Bound(0, 0.5, "s"), "compute": Bound(0, 0.5, "s"),
    "command_frame_bytes": Bound(1, 1000, "bytes", integer=True), "baud": Bound(300, 1e7, "baud"),
    "packetization_chars": Bound(0, 1000, "chars"), "air": Bound(0, 0.5, "s"),
}  # fmt: skip
# [claims]: how the claims of notebook 06 are decided (docs/design.md, decision 16)
_CLAIMS_KEYS = {"trials": "trials", "trials_fast": "trials_fast", "development_seeds": "development_seeds",
                "block_a_first_seed": "block_a_seed", "block_b_first_seed": "block_b_seed",
                "confidence": "confidence", "resamples": "resamples", "bootstrap_seed": "bootstrap_seed"}
_CLAIMS_BOUNDS = {
    "trials": Bound(20, 10000, integer=True), "trials_fast": Bound(2, 10000, integer=True),
    "development_seeds": Bound(0, 2**31, integer=True), "block_a_seed": Bound(0, 2**31, integer=True),
    "block_b_seed": Bound(0, 2**31, integer=True), "confidence": Bound(0.5, 1, lo_open=True, hi_open=True),
    "resamples": Bound(999, 10**6, integer=True), "bootstrap_seed": Bound(0, 2**63, integer=True),
}  # fmt: skip


@dataclass(frozen=True)
class PipelineLatency:
    """The parts of the loop's command latency (``[pipeline_latency]`` of ``data/experiment.toml``).

    From the camera frame a control step is computed at to the command in force on the robot:
    the camera's delivery delay, tracking, computation (observer + controller + allocation) and
    the radio frame (the host's serial line into its XBee, the air hop, the robot XBee's serial
    line into the microcontroller, 10 bits a byte). Units: frames, s, bytes, baud, characters.

    Attributes
    ----------
    camera, tracking, compute, air : float
        s; ``camera`` is the camera's delivery delay after the exposure.
    command_frame_bytes : int
        Bytes of one command frame on the wire.
    baud : float
        The XBee's serial rate.
    packetization_chars : float
        The XBee's packetization timeout, in character times.
    """

    camera: float
    tracking: float
    compute: float
    command_frame_bytes: int
    baud: float
    packetization_chars: float
    air: float
    source: str = field(default="<PipelineLatency>", compare=False)

    def __post_init__(self):
        values = {k: getattr(self, k) for k in _PIPELINE_KEYS}
        for key, value in values.items():
            if isinstance(value, bool) or not (isinstance(value, int | float) and math.isfinite(value)):
                raise ParameterError(
                    f"{self.source}: [pipeline_latency] {key} = {value!r} must be a finite number")
        check_bounds(self.source, values, _PIPELINE_BOUNDS,
                     {k: f"[pipeline_latency] {k}" for k in _PIPELINE_KEYS})  # fmt: skip

    @property
    def radio(self) -> float:
        """s, ``(2 command_frame_bytes + packetization_chars) 10 / baud + air``."""
        return (2 * self.command_frame_bytes + self.packetization_chars) * 10.0 / self.baud + self.air

    def parts(self) -> dict[str, float]:
        """``{part: s}``: camera, tracking, compute, radio."""
        return {"camera": self.camera, "tracking": self.tracking, "compute": self.compute,
                "radio": self.radio}

    @property
    def total(self) -> float:
        """s, the sum of :meth:`parts`: the default loop's ``latency_s``."""
        return float(sum(self.parts().values()))


@dataclass(frozen=True)
class ClaimsSettings:
    """How the claims of section IV-B are decided (``[claims]`` of ``data/experiment.toml``;
    docs/design.md, decision 16; :mod:`fishlab.experiment.uncertainty`). Frozen.

    The seed rule: block A is the ``trials`` consecutive seeds from ``block_a_seed``, block B the
    ``trials`` consecutive seeds from ``block_b_seed``; the two blocks are disjoint from each other
    and from the development seeds ``0 .. development_seeds - 1``.

    Attributes
    ----------
    trials : int
        Trials per block and controller (>= 20).
    trials_fast : int
        The same under ``FISHLAB_FAST=1`` (>= 2, <= ``trials``): the first seeds of each block.
    development_seeds : int
        Seeds ``0 .. development_seeds - 1`` were used while the project was developed; no block
        may contain one.
    block_a_seed, block_b_seed : int
        First seed of block A (the claims table) and of block B (the check).
    confidence : float
        Confidence level of the bootstrap intervals, in (0.5, 1).
    resamples : int
        Bootstrap resamples per interval.
    bootstrap_seed : int
        Seed of the bootstrap's ``numpy.random.Generator``.
    source : str
        Where the values came from (error messages).
    """

    trials: int
    trials_fast: int
    development_seeds: int
    block_a_seed: int
    block_b_seed: int
    confidence: float
    resamples: int
    bootstrap_seed: int
    source: str = "<ClaimsSettings>"

    def __post_init__(self):
        where = {name: f"[claims] {key}" for key, name in _CLAIMS_KEYS.items()}
        values = {}
        for name in _CLAIMS_KEYS.values():
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
                raise ParameterError(f"{self.source}: {where[name]} = {value!r} must be a finite number")
            values[name] = value
        check_bounds(self.source, values, _CLAIMS_BOUNDS, where)
        for name in _CLAIMS_KEYS.values():
            if name != "confidence":
                object.__setattr__(self, name, int(getattr(self, name)))
        object.__setattr__(self, "confidence", float(self.confidence))

        def fail(name, bound):
            raise ParameterError(f"{self.source}: {where[name]} = {getattr(self, name)!r} {bound}")

        if self.trials_fast > self.trials:
            fail("trials_fast", f"must be <= [claims] trials = {self.trials}")
        for name in ("block_a_seed", "block_b_seed"):
            if getattr(self, name) < self.development_seeds:
                fail(name, f"must be >= [claims] development_seeds = {self.development_seeds} (the seeds "
                           f"0 .. {self.development_seeds - 1} the project was developed on)")
        a, b = self.block_a_seed, self.block_b_seed
        if a < b + self.trials and b < a + self.trials:
            fail("block_b_seed", f"must keep block B (seeds {b} .. {b + self.trials - 1}) disjoint from "
                                 f"block A (seeds {a} .. {a + self.trials - 1})")

    def trials_per_block(self, fast: bool = False) -> int:
        """``trials_fast`` when ``fast`` (``FISHLAB_FAST=1``), else ``trials``."""
        return self.trials_fast if fast else self.trials

    def seeds(self, block: str, fast: bool = False) -> tuple[int, ...]:
        """The seeds of ``block`` (``"A"`` or ``"B"``): :meth:`trials_per_block` consecutive
        seeds from its first seed."""
        if block not in ("A", "B"):
            raise ValueError(f"ClaimsSettings.seeds: block must be 'A' or 'B', got {block!r}")
        first = self.block_a_seed if block == "A" else self.block_b_seed
        return tuple(range(first, first + self.trials_per_block(fast)))

    @classmethod
    def default(cls) -> ClaimsSettings:
        """``[claims]`` of ``data/experiment.toml``."""
        return ExperimentConfig.default().claims


#: Number of ``[paper_segment_N]`` sections (the five velocity steps of section IV-B).
PAPER_SEGMENT_COUNT = 5

_SCHEMA: dict[str, dict[str, str]] = {
    "tank": {"margin": "tank_margin"},
    "paper_reference": {
        "start_x": "paper_start_x",
        "start_y": "paper_start_y",
        "psi0_deg": "paper_psi0",
        "duration": "duration",
    },
    **{
        f"paper_segment_{k}": {
            "t_start": f"seg{k}_t_start",
            "u_r": f"seg{k}_u_r",
            "omega_r": f"seg{k}_omega_r",
        }
        for k in range(1, PAPER_SEGMENT_COUNT + 1)
    },
    "circle": {"radius": "circle_radius", "speed": "circle_speed", "laps": "circle_laps"},
    "figure_eight": {"radius": "eight_radius", "speed": "eight_speed"},
    "lawnmower": {
        "lane_length": "mower_lane_length",
        "lane_spacing": "mower_lane_spacing",
        "lanes": "mower_lanes",
        "speed": "mower_speed",
    },
    "timing": {"control_period": "control_period"},
    "frames": {"pixel_noise_std": "frame_noise_std", "blur_sigma": "frame_blur_sigma"},
    "initial_conditions": {"position_std": "init_position_std", "heading_std_deg": "init_heading_std"},
    "metrics": {"steady_state_window": "steady_state_window", "bound_tolerance_deg": "bound_tolerance"},
    "experiment": {"trials": "trials"},
    "controller_scaling": {"min_heldout_r2": "scaling_min_heldout_r2"},
}
_DEGREES = ("paper_psi0", "init_heading_std", "bound_tolerance")
# Plausibility bounds in the file's units (checked by from_toml after the relations of
# __post_init__); t_s is safety-relevant (the live loop's control period).
_SPEED, _TURN = Bound(-0.2, 0.2, "m/s"), Bound(-1, 1, "rad/s")
_BOUNDS = {
    "tank_margin": Bound(0, 0.5, "m"), "paper_start_x": Bound(0, 10, "m"), "paper_start_y": Bound(0, 10, "m"),
    "paper_psi0": Bound(-360, 360, "deg"), "duration": Bound(0, 3600, "s", lo_open=True),
    **{f"seg{k}_t_start": Bound(0, 3600, "s") for k in range(1, PAPER_SEGMENT_COUNT + 1)},
    **{f"seg{k}_u_r": _SPEED for k in range(1, PAPER_SEGMENT_COUNT + 1)},
    **{f"seg{k}_omega_r": _TURN for k in range(1, PAPER_SEGMENT_COUNT + 1)},
    "circle_radius": Bound(0, 5, "m", lo_open=True), "circle_speed": Bound(0, 0.2, "m/s", lo_open=True),
    "circle_laps": Bound(0, 100, lo_open=True), "eight_radius": Bound(0, 5, "m", lo_open=True),
    "eight_speed": Bound(0, 0.2, "m/s", lo_open=True), "mower_lane_length": Bound(0, 10, "m", lo_open=True),
    "mower_lane_spacing": Bound(0, 5, "m", lo_open=True), "mower_lanes": Bound(1, 100, integer=True),
    "mower_speed": Bound(0, 0.2, "m/s", lo_open=True), "control_period": Bound(0.05, 10, "s"),
    "bound_tolerance": Bound(0, 5, "deg"),
    "frame_noise_std": Bound(0, 100, "grey levels"), "frame_blur_sigma": Bound(0, 20, "px"),
    "init_position_std": Bound(0, 1, "m"), "init_heading_std": Bound(0, 180, "deg"),
    "steady_state_window": Bound(0, 3600, "s", lo_open=True), "trials": Bound(1, 1000, integer=True),
    "scaling_min_heldout_r2": Bound(0, 1),
}  # fmt: skip
_SOURCE = {name: (sec, key) for sec, keys in _SCHEMA.items() for key, name in keys.items()}
# the tank's size has one source, the camera file (data/camera.toml, [tank])
_SOURCE |= {
    "tank_length": ("tank", "length (data/camera.toml)"),
    "tank_width": ("tank", "width (data/camera.toml)"),
}
_POSITIVE = (
    "tank_length", "tank_width", "duration", "circle_radius", "circle_speed", "circle_laps",
    "eight_radius", "eight_speed", "mower_lane_length", "mower_lane_spacing", "mower_lanes",
    "mower_speed", "control_period", "steady_state_window", "trials",
)  # fmt: skip
_NON_NEGATIVE = (
    "tank_margin", "bound_tolerance", "init_position_std", "init_heading_std", "frame_noise_std",
    "frame_blur_sigma",
)  # fmt: skip


@dataclass(frozen=True)
class ExperimentConfig:
    """Settings of the simulated section IV-B experiment (SI units, radians).

    Attributes
    ----------
    tank_length, tank_width, tank_margin : m
    paper_start_x, paper_start_y : m, the reference start (chosen, see the TOML file).
    paper_psi0 : rad, ``psi_r(0) = pi``.
    duration : s, trial length.
    seg{k}_t_start, seg{k}_u_r, seg{k}_omega_r : s, m/s, rad/s, the paper's velocity steps.
    circle_*, eight_*, mower_* : parameters of the ready-made references.
    control_period : s, ``t_s``.
    loop, loop_paper_literal : LoopOptions, ``[loop]`` (the default loop) and
    ``[loop_paper_literal]`` (the earlier loop).
    pipeline_latency : PipelineLatency, ``[pipeline_latency]``: a loop's ``latency = "pipeline"``
    is its :attr:`PipelineLatency.total`.
    frame_noise_std : grey levels.  frame_blur_sigma : px (``measurement="frames"``).
    init_position_std : m.  init_heading_std : rad.
    steady_state_window : s.  bound_tolerance : rad (fins at the amplitude bound).  trials : -.
    scaling_min_heldout_r2 : -, the held-out R^2 a scaling function needs to enter the controllers
        (``fishlab.scaling.controller_scaling``; the others are the printed form, K = 1).
    claims : ClaimsSettings, ``[claims]``: the seed blocks and the bootstrap of the claims.
    The camera (frame rate, noise, dropouts) is :class:`fishlab.identification.observer.CameraModel`.
    source : str, the file the values came from.
    """

    tank_length: float
    tank_width: float
    tank_margin: float
    paper_start_x: float
    paper_start_y: float
    paper_psi0: float
    duration: float
    seg1_t_start: float
    seg1_u_r: float
    seg1_omega_r: float
    seg2_t_start: float
    seg2_u_r: float
    seg2_omega_r: float
    seg3_t_start: float
    seg3_u_r: float
    seg3_omega_r: float
    seg4_t_start: float
    seg4_u_r: float
    seg4_omega_r: float
    seg5_t_start: float
    seg5_u_r: float
    seg5_omega_r: float
    circle_radius: float
    circle_speed: float
    circle_laps: float
    eight_radius: float
    eight_speed: float
    mower_lane_length: float
    mower_lane_spacing: float
    mower_lanes: float
    mower_speed: float
    control_period: float
    frame_noise_std: float
    frame_blur_sigma: float
    init_position_std: float
    init_heading_std: float
    steady_state_window: float
    bound_tolerance: float
    trials: float
    scaling_min_heldout_r2: float
    loop: LoopOptions
    loop_paper_literal: LoopOptions
    claims: ClaimsSettings
    pipeline_latency: PipelineLatency | None = None
    source: str = "<ExperimentConfig>"

    def __post_init__(self):
        def fail(name, bound):
            sec, key = _SOURCE[name]
            value = getattr(self, name)
            shown = math.degrees(value) if name in _DEGREES else value
            raise ParameterError(f"{self.source}: [{sec}] {key} = {shown!r} {bound}")

        for f in fields(self):
            if f.name in ("source", "loop", "loop_paper_literal", "claims", "pipeline_latency"):
                continue
            if not math.isfinite(getattr(self, f.name)):
                fail(f.name, "must be finite")
        for name, section in (("loop", "loop"), ("loop_paper_literal", "loop_paper_literal")):
            loop = getattr(self, name)
            if not isinstance(loop, LoopOptions):
                raise ParameterError(f"{self.source}: [{section}] must give a LoopOptions")
            if not loop.latency_s < self.control_period:
                raise ParameterError(f"{self.source}: [{section}] latency = {loop.latency_s!r} s must be < "
                                     f"[timing] control_period = {self.control_period!r} s")
        for name in _POSITIVE:
            if getattr(self, name) <= 0:
                fail(name, "must be > 0")
        for name in _NON_NEGATIVE:
            if getattr(self, name) < 0:
                fail(name, "must be >= 0")
        for name in ("mower_lanes", "trials"):
            if getattr(self, name) != int(getattr(self, name)):
                fail(name, "must be a whole number")
        if 2 * self.tank_margin >= min(self.tank_length, self.tank_width):
            fail("tank_margin", "leaves no room inside the tank")
        starts = [getattr(self, f"seg{k}_t_start") for k in range(1, PAPER_SEGMENT_COUNT + 1)]
        if starts[0] != 0.0:
            fail("seg1_t_start", "must be 0 (the reference starts at t = 0)")
        for k in range(1, PAPER_SEGMENT_COUNT):
            if starts[k] <= starts[k - 1]:
                fail(f"seg{k + 1}_t_start", f"must be > the previous segment's t_start {starts[k - 1]}")
        if self.steady_state_window > self.duration:
            fail("steady_state_window", f"must be <= duration = {self.duration} s")

    @classmethod
    def from_toml(cls, path) -> ExperimentConfig:
        """Load and validate a file laid out like ``data/experiment.toml``; the tank's length and
        width come from ``data/camera.toml`` (``[tank]``), their one source."""
        from fishlab.calibration import load_camera_file

        kinds = {sec: dict.fromkeys(keys, float) for sec, keys in _SCHEMA.items()}
        kinds |= {sec: dict(_LOOP_KEYS) for sec in _LOOP_SECTIONS.values()}
        kinds["pipeline_latency"] = dict.fromkeys(_PIPELINE_KEYS, float)
        kinds["claims"] = dict.fromkeys(_CLAIMS_KEYS, float)
        table = read_toml_strict(Path(path), kinds)
        values = {name: float(table[sec][key]) for sec, keys in _SCHEMA.items() for key, name in keys.items()}
        raw = dict(values)
        for name in _DEGREES:
            values[name] = math.radians(values[name])
        values["tank_length"], values["tank_width"] = load_camera_file()[0].tank_size
        pipe = table["pipeline_latency"]
        if pipe["command_frame_bytes"] != int(pipe["command_frame_bytes"]):
            raise ParameterError(f"{path}: [pipeline_latency] command_frame_bytes = "
                                 f"{pipe['command_frame_bytes']!r} must be a whole number of bytes")
        pipeline = PipelineLatency(**{k: pipe[k] for k in _PIPELINE_KEYS if k != "command_frame_bytes"},
                                   command_frame_bytes=int(pipe["command_frame_bytes"]),
                                   source=str(path))  # fmt: skip
        loops = {}
        for name, sec in _LOOP_SECTIONS.items():
            t = table[sec]
            latency = t["latency"]
            if latency == "pipeline":
                latency = pipeline.total
            elif isinstance(latency, str | bool) or not isinstance(latency, int | float):
                raise ParameterError(f"{path}: [{sec}] latency = {latency!r} must be a number of seconds or "
                                     "\"pipeline\" (the sum of [pipeline_latency])")
            loops["loop" if name == "default" else "loop_paper_literal"] = LoopOptions(
                t["feedback"], t["sampling"], latency, t["walls"], t["servo_model"], t["command_effect"],
                source=f"{path}: [{sec}]")
        claims = ClaimsSettings(**{name: table["claims"][key] for key, name in _CLAIMS_KEYS.items()},
                                source=str(path))
        config = cls(**values, **loops, claims=claims, pipeline_latency=pipeline, source=str(path))
        check_bounds(path, raw, _BOUNDS, schema_keys(_SCHEMA))
        return config

    @classmethod
    def default(cls) -> ExperimentConfig:
        """``data/experiment.toml`` (loaded once and cached: every trial asks for it)."""
        return _default()

    @property
    def paper_segments(self) -> list[tuple[float, float, float]]:
        """``[(t_start, u_r, omega_r), ...]`` of section IV-B (s, m/s, rad/s)."""
        return [
            (getattr(self, f"seg{k}_t_start"), getattr(self, f"seg{k}_u_r"), getattr(self, f"seg{k}_omega_r"))
            for k in range(1, PAPER_SEGMENT_COUNT + 1)
        ]

    @property
    def tank_centre(self) -> tuple[float, float]:
        """Centre of the tank in m."""
        return (0.5 * self.tank_length, 0.5 * self.tank_width)


@lru_cache(maxsize=1)
def _default() -> ExperimentConfig:
    return ExperimentConfig.from_toml(data_path("experiment.toml"))


def experiment_config(path=None) -> ExperimentConfig:
    """:meth:`ExperimentConfig.default` (``path`` None) or :meth:`ExperimentConfig.from_toml`.

    The former spelling, kept while notebook 06 and :mod:`fishlab.experiment.simulation` use it;
    new code calls the class methods.
    """
    return _default() if path is None else ExperimentConfig.from_toml(path)
