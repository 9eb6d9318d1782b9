"""Closed-loop simulation of the section IV-B experiment on the fin-resolved plant.

One trial (:func:`run_trial`) reproduces the experiment's loop in simulated time:

* **Plant**: :func:`fishlab.model.simulate_plant` (blade-element fins, eq. 7), beat by beat;
  ``blade="full"`` (default) or ``"reduced"`` chooses whether each span element's normal velocity
  includes the body's motion (:data:`fishlab.model.BLADE_MODELS`).
* **Camera**: the true pose at every camera frame (``frame_rate`` of ``data/observer.toml``,
  30 Hz) measured by :class:`fishlab.identification.observer.CameraModel` (marker pixel noise, dropped frames;
  seeded), or the exact pose (``measurement="exact"``), or rendered frames located by the real
  tracker (``measurement="frames"``: :mod:`fishlab.hardware.camera`, :mod:`fishlab.hardware.vision`).
* **Observer**: :class:`~fishlab.identification.observer.PoseObserver` (high-gain observer) turns the
  poses into
  ``(X, Y, psi, v_cx, v_cy, omega_z)``. Controllers only ever see this estimate, never the true
  state. Its heading is continuous; before it is handed over, it is moved by a multiple of
  ``2 pi`` onto the branch nearest ``psi_r`` (the same physical heading).
* **The loop** (:class:`fishlab.settings.LoopOptions`, ``[loop]`` of ``data/experiment.toml``;
  docs/design.md, decisions 7, 9 and 13): its decisions are :class:`fishlab.control.loop.LoopPolicy`'s,
  the same object the live session uses. A control step every ``t_s = 1 s``, taken at the first
  camera frame at or after ``t_k = k t_s`` (``[timing]``); the controller gets the policy's
  feedback view (``feedback="beat_average"``: the estimates of the last ``T_p`` seconds averaged,
  the pose advanced to the step; ``"beat_average_velocity"``; ``"instantaneous"``) with the heading
  on the branch nearest ``psi_r``. A command reaches the robot ``latency_s`` after its step and,
  with ``command_effect="on_arrival"`` (the default, as the firmware does), restarts the fin beat
  at phase 0 there; the beats then run back to back until the next command. With
  ``"next_beat"`` it takes effect at the first start of the running beat grid (beats starting
  at the samples, ``sampling="beat_start"``, or half a beat after them, ``"mid_beat"``) at or
  after its arrival. Before the first command the fins are still. The default loop's latency is
  the sum of the pipeline's parts (``[pipeline_latency]``: camera frame, tracking, computation,
  radio frame; :class:`fishlab.settings.PipelineLatency`). ``walls`` and ``servo_model`` switch on
  the plant's tank walls and servos (:class:`fishlab.model.WallParams`,
  :class:`fishlab.model.ServoParams`). :meth:`LoopOptions.paper_literal` is the earlier loop
  (instantaneous, mid-beat, 0.35 s at the next beat: every command ran over
  ``[t_k + 0.5, t_k + 1.5)``, no walls, no servos). The wall-clock time of the controller does
  not affect simulated time (it is recorded as the solve time).
* **Controllers**: :class:`fishlab.control.Backstepping` (outer loop + auxiliary system,
  inner-loop allocation eq. 39, ``solver="fast"`` by default) or :class:`fishlab.control.PID`,
  or any object implementing :class:`fishlab.control.common.Controller`.

The metrics (:mod:`fishlab.metrics`) are computed from the true trajectory at the camera frame
times over ``[0, duration]``; the fins-at-bound fraction from the commands; the wall-contact
time from every integration step of the plant. :func:`paper_experiment` runs the paper's five
trials per controller from seeded "similar" initial conditions (``[initial_conditions]``): the
same initial state and camera-noise stream for both controllers in trial ``i``.
"""

from __future__ import annotations

import math
import time
import warnings
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from fishlab.control import PID, Backstepping
from fishlab.control.allocation import AllocationSettings
from fishlab.control.common import Controller, FinCommand
from fishlab.control.loop import LoopPolicy
from fishlab.hardware.camera import SyntheticCamera
from fishlab.hardware.vision import MarkerTracker, Pose
from fishlab.identification.observer import CameraModel, PoseObserver
from fishlab.metrics import (
    EXTRA_METRIC_KEYS,
    METRIC_KEYS,
    MetricWindowWarning,
    control_effort,
    error_score,
    fins_at_bound_fraction,
    orientation_error,
    position_error,
    steady_state_mean,
    wrap_angle,
)
from fishlab.model import (
    BeatPair,
    ServoParams,
    WallParams,
    check_blade,
    inside_tank,
    simulate_averaged,
    simulate_plant,
    wall_contact_time,
)
from fishlab.params import FinBeat, RobotParams
from fishlab.reference import Reference, paper_reference
from fishlab.scaling import SCALING_ENV, choose_robot
from fishlab.settings import ExperimentConfig, LoopOptions, experiment_config

__all__ = [
    "CONTROLLERS",
    "LoopOptions",
    "DEFAULT_SCALING",
    "MEASUREMENTS",
    "PLANT_MODELS",
    "Trial",
    "Experiment",
    "run_trial",
    "paper_experiment",
    "compare",
    "make_controller",
    "resolve_scaling",
    "scaling_kind",
    "SCALING_KINDS",
    "initial_state_near",
    "trial_seeds",
]

#: Controller names :func:`run_trial` accepts (or pass a Controller instance).
CONTROLLERS = ("backstepping", "pid")
#: Plant models: the fin-resolved plant (truth) or, as a diagnostic, the averaged model (10).
PLANT_MODELS = ("plant", "averaged")
#: Measurement chains: camera model noise (default), exact poses, rendered frames + tracker.
MEASUREMENTS = ("camera", "exact", "frames")
#: The default ``scaling`` argument: the chosen robot's identified scaling functions as the
#: controllers use them (:func:`fishlab.scaling.choose_robot`: ``FISHLAB_SCALING``, else
#: ``data/scaling.toml``; a component whose fit fails its held-out validation replaced by K = 1).
DEFAULT_SCALING = "identified"
#: What :func:`resolve_scaling` reports as the kind of scaling a trial used (``Trial.info``).
SCALING_KINDS = ("identified", "fitted", "unit", "custom", "none", "controller")

_EPS = 1e-9


# --- set-up helpers ---------------------------------------------------------------------------
def scaling_kind(scaling=DEFAULT_SCALING) -> str:
    """Which kind of scaling :func:`run_trial`'s ``scaling`` argument is: ``"identified"``,
    ``"fitted"``, ``"unit"`` (K = 1) or ``"custom"`` (a Scaling object); raises ``ValueError``
    otherwise."""
    if scaling is None or (isinstance(scaling, str) and scaling == "unit"):
        return "unit"
    if isinstance(scaling, str):
        if scaling not in (DEFAULT_SCALING, "fitted"):
            raise ValueError(
                f"scaling must be 'identified', 'fitted', 'unit', None or a Scaling, got {scaling!r}"
            )
        return scaling
    if not hasattr(scaling, "factors"):
        raise ValueError("scaling must provide factors(beat, side)")
    return "custom"


def resolve_scaling(scaling=DEFAULT_SCALING):
    """``(scaling_object_or_None, description)`` for :func:`run_trial`'s ``scaling`` argument.

    ``"identified"``: the chosen robot's scaling as the controllers use it
    (:func:`fishlab.scaling.choose_robot`: ``FISHLAB_SCALING``, else ``data/scaling.toml``;
    :func:`fishlab.scaling.controller_scaling` of it; an error if it cannot be loaded or was
    identified for another robot file than ``FISHLAB_ROBOT``'s, never a silent K = 1): the
    identified functions that pass their held-out validation, K = 1 for the others (design
    record, decision 12). ``"fitted"``: every function of that file as fitted (for comparison).
    ``None`` or ``"unit"``: K = 1. Anything else is used as the scaling object
    (``factors(beat, side)``).
    """
    kind = scaling_kind(scaling)
    if kind == "unit":
        return None, "K = 1 (unscaled)"
    if kind in ("identified", "fitted"):
        choice = choose_robot()
        if kind == "identified":
            scaling = choice.scaling()
            what = "identified (fishlab.scaling.controller_scaling(): {})"
        else:
            scaling = choice.fitted_scaling()
            what = "fitted ({}, every function as identified)"
        if scaling is None:
            return None, f"K = 1 (the chosen scaling: {SCALING_ENV}=unit)"
        return scaling, what.format(scaling.source)
    return scaling, repr(scaling)


def make_controller(name: str, robot: RobotParams, scaling=None, solver: str = "fast", gains=None,
                    sample_time: float = 1.0, allocation=None) -> Controller:  # fmt: skip
    """``fishlab.control.Backstepping`` or ``fishlab.control.PID`` by name, built for ``robot``;
    ``allocation``: the backstepping allocation's :class:`AllocationSettings` (None: the file's)."""
    if name not in CONTROLLERS:
        raise ValueError(f"controller must be one of {CONTROLLERS} or a Controller instance, got {name!r}")
    if name == "backstepping":
        options = None if allocation is None else {"settings": allocation}
        return Backstepping(robot, gains=gains, scaling=scaling, solver=solver, sample_time=sample_time,
                            allocation_options=options)  # fmt: skip
    return PID(robot, gains=gains, sample_time=sample_time)


def initial_state_near(reference: Reference, rng: np.random.Generator,
                       config: ExperimentConfig | None = None) -> np.ndarray:  # fmt: skip
    """A "similar" initial condition (section IV-B): at rest at the reference start plus Gaussian
    offsets (``[initial_conditions]``: std in m for X and Y, in rad for the heading)."""
    if not isinstance(rng, np.random.Generator):
        raise ValueError("initial_state_near: rng must be a numpy.random.Generator")
    cfg = experiment_config() if config is None else config
    X0, Y0, psi0 = reference.pose(reference.t0)
    dx, dy = rng.normal(0.0, cfg.init_position_std, 2)
    dpsi = rng.normal(0.0, cfg.init_heading_std)
    return np.array([X0 + dx, Y0 + dy, psi0 + dpsi, 0.0, 0.0, 0.0])


def trial_seeds(seed: int) -> tuple[np.random.Generator, np.random.Generator, np.random.Generator]:
    """Independent generators (initial condition, camera noise, rendered frames) of one seed."""
    init, camera, frames = np.random.SeedSequence(seed).spawn(3)
    return np.random.default_rng(init), np.random.default_rng(camera), np.random.default_rng(frames)


# --- the result of one trial --------------------------------------------------------------------
@dataclass
class Trial:
    """One closed-loop trial.

    Attributes
    ----------
    controller : str
        ``"backstepping"``, ``"pid"`` or the controller's class name.
    reference : Reference
    seed : int
    duration : float
        s; metrics cover ``[0, duration]``.
    scaling : str
        Description of the scaling functions the controller used.
    measurement : str
    initial_state : ndarray (6,)
    t : ndarray (n,)
        Camera frame times in s, ``0, 1/30, ...`` up to ``duration``.
    state : ndarray (n, 6)
        True plant state at ``t``.
    measured : ndarray (n, 3)
        Camera poses ``(X, Y, psi)`` (heading wrapped), NaN rows for dropped frames.
    estimate : ndarray (n, 6)
        Observer estimate after each frame (NaN before the first pose).
    control_t : ndarray (m,)
        Control sample times ``t_k`` in s.
    commands : ndarray (m, 3)
        ``(gamma_AR, gamma_AL, zeta)`` per control step (rad, rad, -).
    solve_times : ndarray (m,)
        Wall-clock time of each ``controller.step`` call in s (the whole control computation,
        the inner-loop solve included; 0 for steps before the first pose).
    beat_start, beat_period : ndarray (b,)
        The executed fin beats (s).
    beat_commands : ndarray (b, 3)
        ``(gamma_AR, gamma_AL, zeta)`` executed in each beat.
    wall_time : float
        s, wall-clock time of the whole trial.
    steady_state_window : float
        s, the window of :meth:`steady_state_orientation_error_deg`.
    info : dict
        The loop's settings: ``loop`` (LoopOptions), ``beat_phase`` and ``command_latency`` (s),
        ``control_period`` (s), ``frame_rate`` (Hz), ``robot``, ``plant_robot``, ``plant_model``,
        ``scaling_kind`` (one of :data:`SCALING_KINDS`: ``"none"`` for the PID, ``"controller"``
        for a Controller instance), ``bound_tolerance`` (rad), ``walls``
        (WallParams or None), ``servo`` (ServoParams or None), ``blade`` (the plant's blade
        element, :data:`fishlab.model.BLADE_MODELS`).
    controller_input : ndarray (m, 6)
        What the controller was given at each step (NaN rows before the first pose): the
        estimate, or its beat-averaged view (``LoopOptions.feedback``); heading on the branch
        nearest ``psi_r``.
    wall_contact_s : float
        s in contact with the tank walls (0 without walls).
    """

    controller: str
    reference: Reference
    seed: int
    duration: float
    scaling: str
    measurement: str
    initial_state: np.ndarray
    t: np.ndarray
    state: np.ndarray
    measured: np.ndarray
    estimate: np.ndarray
    control_t: np.ndarray
    commands: np.ndarray
    solve_times: np.ndarray
    beat_start: np.ndarray
    beat_period: np.ndarray
    beat_commands: np.ndarray
    wall_time: float
    steady_state_window: float = 40.0
    info: dict = field(default_factory=dict)
    controller_input: np.ndarray | None = None
    wall_contact_s: float = 0.0

    @property
    def reference_pose(self) -> np.ndarray:
        """``(X_r, Y_r, psi_r)`` at ``t``, shape (n, 3)."""
        return self.reference.pose(self.t)

    def position_error(self) -> np.ndarray:
        """Position error over ``t`` in m (Fig. 5)."""
        return position_error(self.state[:, :2], self.reference_pose[:, :2])

    def orientation_error(self) -> np.ndarray:
        """Wrapped orientation error ``|psi - psi_r|`` over ``t`` in rad (Fig. 6)."""
        return orientation_error(self.state[:, 2], self.reference_pose[:, 2])

    def effort(self) -> float:
        """Summed integrals of both fins' amplitudes over ``[0, duration]`` in rad s (Fig. 8)."""
        if self.beat_start.size == 0:
            return 0.0
        return control_effort(self.beat_start, self.beat_period, self.beat_commands[:, 0],
                              self.beat_commands[:, 1], self.duration)  # fmt: skip

    def steady_state_orientation_error_deg(self) -> float:
        """Mean orientation error over the last ``steady_state_window`` s, in deg; NaN with a
        :class:`fishlab.metrics.MetricWindowWarning` for a trial shorter than the window."""
        return math.degrees(steady_state_mean(self.t, self.orientation_error(), self.steady_state_window))

    def orientation_error_after_deg(self, t_from: float) -> float:
        """Mean orientation error over the frames with ``t >= t_from`` (s), in deg; NaN when the
        trial is not longer than ``t_from`` (the paper's heading changes "particularly at
        t >= 150": :data:`fishlab.metrics.HEADING_STEP_TIME`), with a
        :class:`fishlab.metrics.MetricWindowWarning` naming the window."""
        if not self.duration > t_from:
            warnings.warn(f"the window t >= {t_from:g} s starts after the {self.duration:g} s trial: the "
                          "orientation error over it is NaN", MetricWindowWarning, stacklevel=2)  # fmt: skip
            return float("nan")
        return math.degrees(float(np.mean(self.orientation_error()[self.t >= t_from])))

    def fins_at_bound_fraction(self) -> float:
        """Fraction of control steps with either commanded amplitude within ``bound_tolerance``
        (``[metrics]`` of ``data/experiment.toml``) of the controller's ``gamma_A,max``."""
        if self.commands.size == 0:
            return 0.0
        robot = self.info.get("robot") or RobotParams.paper()
        tol = self.info.get("bound_tolerance", ExperimentConfig.default().bound_tolerance)
        return fins_at_bound_fraction(self.commands[:, 0], self.commands[:, 1], robot.amplitude_max, tol)

    def metrics(self) -> dict[str, float]:
        """The keys of one controller's entry in :meth:`Experiment.summary` (docs/design.md),
        then :data:`fishlab.metrics.EXTRA_METRIC_KEYS`.

        ``position_error_m`` / ``_std_m``: time mean / std of the position error (m);
        ``orientation_error_deg`` / ``_std_deg``: the same for the orientation error (deg);
        ``effort``: rad s; ``solve_time_s``: median control-step time (s);
        ``steady_state_orientation_error_deg``: deg; ``fins_at_bound_fraction``: -;
        ``wall_contact_s``: s.
        """
        p_mean, p_std = error_score(self.position_error())
        o_mean, o_std = error_score(self.orientation_error())
        out = {
            "position_error_m": p_mean,
            "position_error_std_m": p_std,
            "orientation_error_deg": math.degrees(o_mean),
            "orientation_error_std_deg": math.degrees(o_std),
            "effort": self.effort(),
            "solve_time_s": float(np.median(self.solve_times)) if self.solve_times.size else 0.0,
            "steady_state_orientation_error_deg": self.steady_state_orientation_error_deg(),
            "fins_at_bound_fraction": self.fins_at_bound_fraction(),
            "wall_contact_s": float(self.wall_contact_s),
        }
        assert tuple(out) == METRIC_KEYS + EXTRA_METRIC_KEYS
        return out


# --- the loop -----------------------------------------------------------------------------------
class _Plant:
    """The plant advanced beat by beat, with a queue of pending commands.

    A command takes effect at its time in one of two ways (:class:`fishlab.control.loop.Effect`):
    ``"on_arrival"`` restarts the fin beat at phase 0 then (a beat in progress is cut there, its
    state and servo angles interpolated at the cut from the integration steps, as the emulator
    does), ``"next_beat"`` waits for the next start of the running beat grid ``phase + n T_p``.
    Before the first command the fins are still.
    """

    def __init__(self, robot: RobotParams, x0, beat_phase: float, model: str = "plant", scaling=None,
                 walls: WallParams | None = None, servo: ServoParams | None = None,
                 blade: str = "full"):  # fmt: skip
        self.robot = robot
        self.blade = blade
        self.model = model
        self.scaling = scaling
        self.walls = walls
        self.servo = servo
        self.fins = (robot.gamma0, robot.gamma0)  # servo angles: at rest at the bias
        self.x = np.asarray(x0, dtype=float).copy()
        self.t_sim = 0.0
        self.phase = beat_phase
        self.pending: deque[tuple[float, FinCommand]] = deque()
        self.current = None  # FinCommand in force (None: fins still)
        self.t_chunks = [np.array([0.0])]
        self.x_chunks = [self.x[None, :].copy()]
        self.beats: list[tuple[float, float, float, float, float]] = []

    def next_beat_start(self, t: float) -> float:
        """First beat start ``>= t`` on the grid ``phase + n T_p`` (n >= 0)."""
        n = max(0, math.ceil((t - self.phase) / self.robot.period - _EPS))
        return self.phase + n * self.robot.period

    def schedule(self, effect, command: FinCommand) -> None:
        """Queue ``command`` to take effect as ``effect`` (:class:`fishlab.control.loop.Effect`) says."""
        if effect.rule == "next_beat":
            self.pending.append((self.next_beat_start(effect.arrival), command))
        else:  # on arrival: the beats restart there and run back to back from it
            self.pending.append((effect.arrival, command))

    def advance(self, t_needed: float) -> None:
        """Simulate beats until the plant has reached ``t_needed`` (s)."""
        r = self.robot
        while self.t_sim < t_needed - _EPS:
            while self.pending and self.pending[0][0] <= self.t_sim + _EPS:
                self.current = self.pending.popleft()[1]
            cut = self.pending[0][0] if self.pending else math.inf  # the next command's effect
            if self.current is None:  # fins still until the first command (or the beat grid's start)
                start = self.phase if self.t_sim < self.phase - _EPS else self.t_sim + r.period
                period = min(start, cut) - self.t_sim
                still = FinBeat(r.gamma0, 0.0, period, 1.0)
                pair, cmd = BeatPair(still, still), (0.0, 0.0, 1.0)
                self._run(pair, cmd, period, None)
                continue
            pair = self.current.beats(r)
            cmd = (self.current.gamma_AR, self.current.gamma_AL, self.current.zeta)
            self._run(pair, cmd, r.period, cut if cut < self.t_sim + r.period - _EPS else None)

    def _run(self, pair: BeatPair, cmd, period: float, cut: float | None) -> None:
        """One beat (or still interval) of ``period`` s from ``t_sim``; with ``cut`` it ends there."""
        if self.model == "plant":
            traj = simulate_plant(self.robot, [pair], self.x, t0=self.t_sim, walls=self.walls,
                                  servo=self.servo, fins0=self.fins, blade=self.blade)  # fmt: skip
        else:  # the controller's own averaged model (10), a diagnostic
            moving = pair.right.gammaA > 0 or pair.left.gammaA > 0  # still fins: u = 0 for any K
            traj = simulate_averaged(self.robot, [pair], self.x, scaling=self.scaling if moving else None,
                                     t0=self.t_sim, walls=self.walls)  # fmt: skip
        t, x, fins = traj.t, traj.x, getattr(traj, "fins", None)
        if cut is not None:  # a command arrives within the beat: the beat ends there
            keep = t < cut - _EPS
            x_cut = np.array([np.interp(cut, t, x[:, j]) for j in range(6)])
            if fins is not None:
                fins_cut = np.array([np.interp(cut, t, fins[:, j]) for j in range(2)])
                fins = np.vstack([fins[keep], fins_cut])
            t, x = np.append(t[keep], cut), np.vstack([x[keep], x_cut])
            period = cut - self.t_sim
        if fins is not None:
            self.fins = tuple(fins[-1])
        self.t_chunks.append(t[1:])
        self.x_chunks.append(x[1:])
        self.beats.append((self.t_sim, period, *cmd))
        self.x = x[-1].copy()
        self.t_sim = float(t[-1])
        if not np.all(np.isfinite(self.x)):
            raise ValueError(f"plant state became non-finite at t = {self.t_sim:g} s")

    def states_at(self, times, lookback: int = 4) -> np.ndarray:
        """True states at ``times`` (within the last ``lookback`` beats), linear interpolation."""
        tt = np.concatenate(self.t_chunks[-lookback:])
        xx = np.concatenate(self.x_chunks[-lookback:])
        if times.size and times[0] < tt[0] - _EPS and lookback < len(self.t_chunks):
            return self.states_at(times, lookback * 2)
        return np.stack([np.interp(times, tt, xx[:, j]) for j in range(6)], axis=-1)

    def trajectory(self) -> tuple[np.ndarray, np.ndarray]:
        return np.concatenate(self.t_chunks), np.concatenate(self.x_chunks)


class _FrameCamera:
    """Rendered frames located by the real marker tracker (``measurement="frames"``):
    :class:`fishlab.hardware.camera.SyntheticCamera` (pixel noise and blur from ``[frames]`` of
    ``data/experiment.toml``) and :class:`fishlab.hardware.vision.MarkerTracker`; or, with
    ``frames``, the images ``frames(i, t, true_state)`` gives (recorded video, the same frames
    a live session reads)."""

    def __init__(self, robot: RobotParams, rng: np.random.Generator, cfg: ExperimentConfig, frames=None):
        self.camera = SyntheticCamera(robot=robot, noise_std=cfg.frame_noise_std,
                                      blur_sigma=cfg.frame_blur_sigma, rng=rng)  # fmt: skip
        self.tracker = MarkerTracker(self.camera.calibration, self.camera.spec)
        self.frames = frames
        self.index = 0

    def measure(self, times, states, rng=None) -> np.ndarray:
        out = np.full((len(times), 3), np.nan)
        for i, (t, x) in enumerate(zip(times, states, strict=True)):
            if self.frames is None:
                image = self.camera.render(Pose(float(x[0]), float(x[1]), float(wrap_angle(x[2]))))
            else:
                image = self.frames(self.index, float(t), x)
            self.index += 1
            pose = self.tracker.locate(image)
            if pose is not None:
                out[i] = (pose.x, pose.y, pose.psi)
        return out


def run_trial(
    controller="backstepping",
    reference: Reference | None = None,
    seed: int = 0,
    duration: float | None = None,
    robot: RobotParams | None = None,
    scaling=DEFAULT_SCALING,
    initial_state=None,
    *,
    plant_robot: RobotParams | None = None,
    measurement: str = "camera",
    plant_model: str = "plant",
    solver: str = "fast",
    gains=None,
    camera: CameraModel | None = None,
    observer_epsilon: float | None = None,
    config: ExperimentConfig | None = None,
    loop: LoopOptions | None = None,
    walls: WallParams | None = None,
    servo: ServoParams | None = None,
    blade: str = "full",
    frames=None,
    allocation: AllocationSettings | None = None,
) -> Trial:
    """Run one closed-loop trial on the fin-resolved plant (see the module docstring).

    Parameters
    ----------
    controller : {"backstepping", "pid"} or Controller
        A name builds the controller for ``robot`` (Backstepping with ``scaling``, ``solver``,
        ``gains``; PID with ``gains``); an instance is ``reset()`` and used as is.
    reference : Reference, optional
        Default :func:`fishlab.reference.paper_reference`.
    seed : int
        Seeds the initial condition (when ``initial_state`` is None) and the camera noise.
    duration : float, optional
        s; default ``reference.duration`` (the paper's: ``duration`` of ``data/experiment.toml``).
    robot : RobotParams, optional
        The controller's model; default the chosen robot (:func:`fishlab.scaling.choose_robot`:
        ``FISHLAB_ROBOT``, else Table I, :meth:`RobotParams.paper`).
    scaling : "identified" (default), "unit", None or Scaling
        The controller's scaling functions, see :func:`resolve_scaling`.
    initial_state : array_like (6,), optional
        Default: :func:`initial_state_near` the reference start.
    plant_robot : RobotParams, optional
        The simulated robot (default ``robot``); differ for model-mismatch studies.
    plant_model : {"plant", "averaged"}
        ``"plant"``: the fin-resolved plant (the simulator's truth). ``"averaged"``: the averaged
        model (10) with ``scaling`` instead, i.e. the controller's own design model, a
        diagnostic that separates model mismatch from controller behaviour.
    measurement : {"camera", "exact", "frames"}
        ``"camera"``: :meth:`CameraModel.measure` (marker noise, dropouts); ``"exact"``: the true
        pose (the observer still estimates the velocities); ``"frames"``: every frame rendered
        by :class:`fishlab.hardware.camera.SyntheticCamera` and located by
        :class:`fishlab.hardware.vision.MarkerTracker` (slow: about 30 x duration frames).
    solver : str
        Backstepping's allocation solver (``"fast"``; ``"ga"`` is the paper's GA).
    camera : CameraModel, optional
        Default :meth:`CameraModel.default` (frame rate, noise, dropouts).
    observer_epsilon : float, optional
        High-gain observer parameter in s (default ``data/observer.toml``).
    config : ExperimentConfig, optional
        Default :func:`fishlab.settings.experiment_config`.
    loop : LoopOptions, optional
        How the loop runs (feedback, sampling, latency, command effect, walls, servos); default
        ``config.loop``
        (``[loop]`` of ``data/experiment.toml``); :meth:`LoopOptions.paper_literal` is the
        earlier loop.
    walls, servo : WallParams, ServoParams, optional
        The contact and servo models used when ``loop.walls`` / ``loop.servo_model`` are on
        (default :meth:`WallParams.default` for ``plant_robot``, :meth:`ServoParams.default`).
    blade : {"full", "reduced"}
        The plant's blade element (:data:`fishlab.model.BLADE_MODELS`): ``"full"`` (default,
        docs/design.md, decision 4) includes the body's motion ``V_b + omega x p(r)`` in each
        span element's normal velocity, ``"reduced"`` only the fin's rotation ``-r gdot`` (the
        form whose averages are (11)-(13), decision 3). Ignored by ``plant_model="averaged"``.
    frames : callable, optional
        With ``measurement="frames"``: ``frames(i, t, true_state) -> BGR image`` of frame ``i`` at
        ``t`` (s), instead of rendering the plant's pose (e.g. recorded video, or the frames a live
        session reads: ``tests/test_loop_policy.py`` feeds both runners the same frames).
    allocation : AllocationSettings, optional
        The backstepping allocation's settings (default ``data/allocation.toml``), e.g.
        ``AllocationSettings.default().with_overrides({"tie_break.rel_tol": 0.05})``; ignored by
        the PID (it has no allocation).

    Returns
    -------
    Trial
    """
    wall = time.perf_counter()
    cfg = experiment_config() if config is None else config
    robot = choose_robot().robot if robot is None else robot
    plant_robot = robot if plant_robot is None else plant_robot
    if not isinstance(robot, RobotParams) or not isinstance(plant_robot, RobotParams):
        raise ValueError("robot and plant_robot must be RobotParams")
    if abs(plant_robot.period - robot.period) > 1e-12:
        raise ValueError("robot and plant_robot must share the fin-beat period")
    reference = paper_reference(cfg) if reference is None else reference
    if not isinstance(reference, Reference):
        raise ValueError("reference must be a fishlab.reference.Reference")
    duration = reference.duration if duration is None else float(duration)
    if not (math.isfinite(duration) and duration > 0):
        raise ValueError(f"duration must be > 0 s, got {duration!r}")
    if reference.t0 != 0.0:
        raise ValueError("run_trial: the reference must start at t = 0")
    if measurement not in MEASUREMENTS:
        raise ValueError(f"measurement must be one of {MEASUREMENTS}, got {measurement!r}")
    check_blade(blade)
    if not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    rng_init, rng_camera, rng_frames = trial_seeds(int(seed))
    if initial_state is None:
        x0 = initial_state_near(reference, rng_init, cfg)
    else:
        x0 = np.asarray(initial_state, dtype=float)
        if x0.shape != (6,) or not np.all(np.isfinite(x0)):
            raise ValueError(f"initial_state must be 6 finite numbers, got {initial_state!r}")
    t_s = cfg.control_period
    loop = cfg.loop if loop is None else loop
    if not isinstance(loop, LoopOptions):
        raise ValueError(f"loop must be a fishlab.settings.LoopOptions, got {type(loop).__name__}")
    T_p = plant_robot.period
    camera = CameraModel.default() if camera is None else camera
    policy = LoopPolicy(loop, t_s, T_p, camera.frame_rate)  # checks the loop's timing
    beat_phase = 0.0 if loop.sampling == "beat_start" else 0.5 * T_p
    if isinstance(controller, str):
        name = controller
        kind = scaling_kind(scaling)  # a bad argument is refused for either controller
        kind = kind if name == "backstepping" else "none"  # PID uses no model: nothing to resolve
        scaling_obj, scaling_name = resolve_scaling(scaling) if kind != "none" else (None, "none (PID)")
        if allocation is not None and not isinstance(allocation, AllocationSettings):
            raise ValueError(f"allocation must be an AllocationSettings, got {type(allocation).__name__}")
        ctrl = make_controller(controller, robot, scaling_obj, solver, gains, t_s, allocation)
    else:
        if not (hasattr(controller, "step") and hasattr(controller, "reset")):
            raise ValueError("controller must be a name in CONTROLLERS or have reset() and step()")
        name, ctrl = type(controller).__name__, controller
        scaling_name = getattr(controller, "scaling_description", "set by the controller")
        kind = "controller"
    ctrl.reset()
    walls_obj = (WallParams.default(plant_robot, (cfg.tank_length, cfg.tank_width)) if walls is None
                 else walls) if loop.walls else None  # fmt: skip
    servo_obj = (ServoParams.default() if servo is None else servo) if loop.servo_model else None
    if walls_obj is not None and not inside_tank(x0[:2], walls_obj, walls_obj.radius):
        raise ValueError(f"initial_state: the robot's centre {tuple(x0[:2])} m must start at least "
                         f"{walls_obj.radius:g} m inside the tank walls (or run without walls)")  # fmt: skip

    if frames is not None and measurement != "frames":
        raise ValueError("run_trial: frames needs measurement='frames'")
    if frames is not None and not callable(frames):
        raise ValueError("run_trial: frames must be callable: frames(i, t, true_state) -> image")
    sensor = _FrameCamera(plant_robot, rng_frames, cfg, frames) if measurement == "frames" else camera
    observer = PoseObserver(epsilon=observer_epsilon)
    frame_dt = 1.0 / camera.frame_rate
    n_frames = math.floor(duration / frame_dt + _EPS) + 1
    frame_t = np.arange(n_frames) * frame_dt
    n_ctrl = math.ceil(duration / t_s - _EPS)

    if plant_model not in PLANT_MODELS:
        raise ValueError(f"plant_model must be one of {PLANT_MODELS}, got {plant_model!r}")
    plant = _Plant(plant_robot, x0, beat_phase, plant_model,
                   resolve_scaling(scaling)[0] if plant_model == "averaged" else None, walls_obj,
                   servo_obj if plant_model == "plant" else None, blade)  # fmt: skip
    measured = np.full((n_frames, 3), np.nan)
    estimate = np.full((n_frames, 6), np.nan)
    controller_input = np.full((n_ctrl, 6), np.nan)
    commands = np.zeros((n_ctrl, 3))
    solve_times = np.zeros(n_ctrl)
    control_t = np.full(n_ctrl, np.nan)
    next_frame = 0
    seen_pose = False

    def feed_frames(stop: int) -> None:
        """Measure and observe the frames up to index ``stop`` (exclusive)."""
        nonlocal next_frame, seen_pose
        if stop <= next_frame:
            return
        idx = slice(next_frame, stop)
        plant.advance(frame_t[stop - 1])
        truth = plant.states_at(frame_t[idx])
        if measurement == "exact":
            poses = truth[:, :3].copy()
            poses[:, 2] = wrap_angle(poses[:, 2])
        else:
            poses = sensor.measure(frame_t[idx], truth, rng_camera)
        measured[idx] = poses
        est = observer.update_many(frame_t[idx], measured[idx])  # = observer.update frame by frame
        seen = seen_pose | np.logical_or.accumulate(est.measured)
        estimate[idx] = np.where(seen[:, None], est.state, np.nan)
        policy.observe_many(frame_t[idx], estimate[idx], est.valid)
        seen_pose = bool(seen[-1])
        next_frame = stop

    # the steps are taken at the first frame at or after each boundary k t_s (LoopPolicy.step_due)
    for k in range(n_ctrl):
        first = int(np.searchsorted(frame_t, policy.boundary(k) - _EPS, side="left"))
        if first >= n_frames:
            break
        feed_frames(first + 1)
        step = policy.step_due(frame_t[first])
        if step is None:
            continue
        t_k = step.t
        control_t[step.k] = t_k
        ref = reference.sample(t_k)
        if not policy.ready:  # no valid estimate yet (observer warm-up): the fins stay still
            command, step_time = FinCommand.neutral(), 0.0
        else:
            x_hat = policy.feedback(t_k, ref.psi_r)
            controller_input[step.k] = x_hat
            tic = time.perf_counter()
            command = ctrl.step(float(t_k), x_hat, ref)
            step_time = time.perf_counter() - tic
            if not isinstance(command, FinCommand):
                raise ValueError(f"controller returned {type(command).__name__}, expected FinCommand")
            for beat, side in ((robot.beat(command.gamma_AR, command.zeta), "right"),
                               (robot.beat(command.gamma_AL, command.zeta), "left")):  # fmt: skip
                robot.check_beat(beat, f"{name} command at t = {t_k:g} s ({side} fin)")
        commands[step.k] = (command.gamma_AR, command.gamma_AL, command.zeta)
        solve_times[step.k] = step_time
        plant.schedule(policy.effect(t_k), command)
    taken = ~np.isnan(control_t)
    control_t, commands, solve_times, controller_input = (
        control_t[taken], commands[taken], solve_times[taken], controller_input[taken])
    feed_frames(n_frames)
    plant.advance(duration)

    t_all, x_all = plant.trajectory()
    inside = t_all <= duration + _EPS
    contact = wall_contact_time(t_all[inside], x_all[inside], walls_obj) if walls_obj is not None else 0.0
    state = np.stack([np.interp(frame_t, t_all, x_all[:, j]) for j in range(6)], axis=-1)
    beats = np.array(plant.beats) if plant.beats else np.zeros((0, 5))
    return Trial(
        controller=name, reference=reference, seed=int(seed), duration=duration, scaling=scaling_name,
        measurement=measurement, initial_state=x0, t=frame_t, state=state, measured=measured,
        estimate=estimate, control_t=control_t, commands=commands, solve_times=solve_times,
        beat_start=beats[:, 0], beat_period=beats[:, 1], beat_commands=beats[:, 2:5],
        wall_time=time.perf_counter() - wall, steady_state_window=cfg.steady_state_window,
        info={"loop": loop, "beat_phase": beat_phase, "command_latency": loop.latency_s,
              "command_effect": loop.command_effect,
              "control_period": t_s, "frame_rate": camera.frame_rate, "plant_robot": plant_robot,
              "robot": robot, "plant_model": plant_model, "scaling_kind": kind,
              "bound_tolerance": cfg.bound_tolerance, "walls": walls_obj, "servo": servo_obj,
              "blade": blade},
        controller_input=controller_input, wall_contact_s=contact,
    )  # fmt: skip


# --- several trials -------------------------------------------------------------------------------
@dataclass
class Experiment:
    """Trials per controller (:func:`paper_experiment`, :func:`compare`).

    Attributes
    ----------
    trials : dict
        ``{controller name: [Trial, ...]}``.
    label : str
    """

    trials: dict[str, list[Trial]]
    label: str = "paper"

    @property
    def controllers(self) -> list[str]:
        """Controller names in run order."""
        return list(self.trials)

    def summary(self) -> dict[str, dict[str, float]]:
        """``{controller: {metric: mean over trials}}`` with the keys of :meth:`Trial.metrics`."""
        out = {}
        for name, trials in self.trials.items():
            rows = [tr.metrics() for tr in trials]
            out[name] = {key: float(np.mean([r[key] for r in rows])) for key in METRIC_KEYS}
        return out

    def means(self) -> dict[str, dict[str, float]]:
        """``{controller: {metric: mean over trials}}`` with every key of :meth:`Trial.metrics`
        (:meth:`summary`'s keys, then :data:`fishlab.metrics.EXTRA_METRIC_KEYS`)."""
        out = {}
        for name, trials in self.trials.items():
            rows = [tr.metrics() for tr in trials]
            out[name] = {key: float(np.mean([r[key] for r in rows])) for key in rows[0]}
        return out

    def steady_state_orientation_error_deg(self, controller: str) -> float:
        """Mean over trials of :meth:`Trial.steady_state_orientation_error_deg`."""
        return float(np.mean([tr.steady_state_orientation_error_deg() for tr in self.trials[controller]]))

    def mean_curve(self, controller: str, kind: str = "position") -> tuple[np.ndarray, np.ndarray]:
        """``(t, error averaged across trials)``: position in m (Fig. 5) or orientation in rad (Fig. 6)."""
        if kind not in ("position", "orientation"):
            raise ValueError(f"kind must be 'position' or 'orientation', got {kind!r}")
        trials = self.trials[controller]
        curves = [tr.position_error() if kind == "position" else tr.orientation_error() for tr in trials]
        n = min(len(c) for c in curves)
        return trials[0].t[:n], np.mean([c[:n] for c in curves], axis=0)

    def wall_time(self) -> float:
        """Total wall-clock seconds of all trials."""
        return float(sum(tr.wall_time for trs in self.trials.values() for tr in trs))


def compare(controllers=CONTROLLERS, trials: int | None = None, seed: int = 0, progress: bool = True,
            label: str = "paper", **trial_kwargs) -> Experiment:  # fmt: skip
    """Run ``trials`` trials of each controller (trial ``i`` uses seed ``seed + i`` for every
    controller: the same initial condition and camera noise).

    ``controllers``: names (``"backstepping"``, ``"pid"``), or a dict ``{label: name or
    Controller}``. ``trial_kwargs`` go to :func:`run_trial` (reference, duration, robot,
    plant_robot, scaling, measurement, ...). ``trials`` defaults to ``[experiment] trials`` (5).
    A tqdm bar shows the trials when ``progress``.
    """
    cfg = trial_kwargs.get("config") or experiment_config()
    n = int(cfg.trials) if trials is None else trials
    if not isinstance(n, int | np.integer) or isinstance(n, bool) or n < 1:
        raise ValueError(f"trials must be a positive integer, got {trials!r}")
    if not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    if isinstance(controllers, str):
        controllers = [controllers]
    named = dict(controllers) if isinstance(controllers, dict) else {c: c for c in controllers}
    if not named:
        raise ValueError("compare: no controller given")
    jobs = [(label_, i) for label_ in named for i in range(n)]
    if progress:
        from tqdm.auto import tqdm

        jobs = tqdm(jobs, desc=f"trials ({label})", unit="trial")
    out: dict[str, list[Trial]] = {c: [] for c in named}
    for c, i in jobs:
        out[c].append(run_trial(named[c], seed=int(seed) + i, **trial_kwargs))
    return Experiment(out, label)


def paper_experiment(trials: int | None = None, seed: int = 0, progress: bool = True,
                     **trial_kwargs) -> Experiment:  # fmt: skip
    """The section IV-B experiment: ``trials`` (default 5) per controller on the paper's reference.

    Returns an :class:`Experiment`; ``.summary()`` gives ``{"backstepping": {...}, "pid": {...}}``.
    """
    return compare(CONTROLLERS, trials=trials, seed=seed, progress=progress, label="paper", **trial_kwargs)
