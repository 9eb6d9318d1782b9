"""How a tiny change of a trial's initial state grows in the closed loop (beyond the paper; notebook 10).

Two trials that differ only by ``delta`` in the initial state (default: 1e-12 m in ``X``; the
same seed, so the same camera-noise stream) are a :class:`PerturbedPair`. This module finds where
and how their difference grows:

* **Where it starts:** :func:`command_difference` per control step and :func:`first_divergence`,
  the first step whose commands ``(gamma_AR, gamma_AL, zeta_f)`` differ by more than a tolerance;
  :func:`step_differences` follows the difference through one control step (the controller's
  input, the nominal inputs ``v`` of eq. (36), the command of the allocation (39), the averaged
  inputs ``u`` of eq. (19)-(21) it realises).
* **How fast it grows:** :func:`divergence` of the true states over time and
  :func:`growth_rate`, the least-squares slope of ``ln |dX|`` (a Lyapunov-like exponent, 1/s)
  over a window between a floor and a ceiling.
* **What the allocation decides at a step:** :func:`allocation_decision` (the fast solver's grid
  node, its basins' minima, the tie-break band of decision 8, which start won, whether ``zeta_f``
  sits at a bound), :func:`decision_changes` between two trials, :func:`near_tie_census` over many
  targets, and :func:`allocation_path`, the allocation along the straight line between two
  targets (a continuous change or a jump between optima).
* **Why the loop amplifies:** :func:`input_jacobian` of eq. (19)-(21) at a command, whose smallest
  singular direction is the valley of (39) (:mod:`fishlab.control.allocation.tiebreak`), and
  :func:`beat_response`, how much one beat of the fin-resolved plant and of the averaged model
  (10) respond to a change of the command along a direction.

SI units, radians; ``zeta_f`` dimensionless. Weighted norms use ``(Q_x, Q_y, Q_w)`` of eq. (39)
(``data/allocation.toml``): ``|x|_Q = sqrt(sum Q_i x_i^2)``, the square root of a cost (39).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from fishlab.control import Backstepping
from fishlab.control.allocation import AllocationSettings, allocate
from fishlab.control.allocation.fast import solve_fast
from fishlab.control.allocation.problem import problem_context
from fishlab.experiment.simulation import DEFAULT_SCALING, Trial, resolve_scaling, run_trial
from fishlab.model import BeatPair, simulate_averaged, simulate_plant
from fishlab.params import RobotParams
from fishlab.settings import experiment_config

__all__ = [
    "DEFAULT_SHIFT",
    "PerturbedPair",
    "perturbed_pair",
    "command_difference",
    "first_divergence",
    "divergence",
    "growth_window",
    "growth_rate",
    "GrowthFit",
    "weighted_norm",
    "step_differences",
    "AllocationDecision",
    "allocation_decision",
    "decision_changes",
    "decision_switches",
    "near_tie_census",
    "allocation_path",
    "input_jacobian",
    "InputJacobian",
    "beat_response",
    "response_ratio",
    "beat_divergence",
    "GrowthDecomposition",
    "growth_decomposition",
    "variance_share",
    "proportionality",
    "share_interval",
    "STUDY_METRICS",
    "metric_rows",
    "spread_rows",
    "first_to_reach",
    "trial_decisions",
    "first_divergence_row",
    "growth_row",
    "valley_analysis",
]

#: The default perturbation: the initial ``X`` moved by 1e-12 m.
DEFAULT_SHIFT = 1e-12

#: Decisions of :class:`AllocationDecision` compared by :func:`decision_changes`.
DECISIONS = ("grid_node", "zeta_bound", "winner", "basins_in_band")


# --- a pair of trials ----------------------------------------------------------------------------
@dataclass
class PerturbedPair:
    """Two trials of one controller and seed whose initial states differ by ``delta``.

    Attributes
    ----------
    controller : str
        ``"backstepping"`` or ``"pid"``.
    seed : int
    delta : ndarray (6,)
        ``perturbed.initial_state - reference.initial_state`` (m, m, rad, m/s, m/s, rad/s), as
        rounded to the states' floating-point numbers.
    reference, perturbed : Trial
        The trial from the seed's initial state, and the one from that state plus ``delta``.
    histories : tuple of dict or None
        Backstepping only: each trial's :meth:`fishlab.control.Backstepping.history_arrays`
        (nominal inputs ``v``, realised inputs ``u``, auxiliary states, ...), else None.
    scaling : Scaling or None
        The scaling functions backstepping's allocation used (None: K = 1, or PID).
    allocation_options : dict
        Backstepping's allocation options (e.g. ``{"tie_break": False}``; empty: the default).
    trial_kwargs : dict
        The other arguments both trials were run with (:func:`perturbed_pair`).
    """

    controller: str
    seed: int
    delta: np.ndarray
    reference: Trial
    perturbed: Trial
    histories: tuple[dict, dict] | None = None
    scaling: object = None
    allocation_options: dict = field(default_factory=dict)
    trial_kwargs: dict = field(default_factory=dict)

    @property
    def trials(self) -> tuple[Trial, Trial]:
        """``(reference, perturbed)``."""
        return self.reference, self.perturbed


def _delta(delta) -> np.ndarray:
    if isinstance(delta, int | float | np.floating) and not isinstance(delta, bool):
        out = np.zeros(6)
        out[0] = float(delta)
    else:
        out = np.asarray(delta, dtype=float)
    if out.shape != (6,) or not np.all(np.isfinite(out)):
        raise ValueError(f"perturbed_pair: delta must be a number (m, added to X) or 6 finite numbers, "
                         f"got {delta!r}")  # fmt: skip
    return out


def perturbed_pair(controller: str = "backstepping", seed: int = 0, delta=DEFAULT_SHIFT,
                   allocation_options: dict | None = None, reference: PerturbedPair | None = None,
                   **trial_kwargs) -> PerturbedPair:  # fmt: skip
    """Run ``controller`` from the seed's initial state and from that state plus ``delta``.

    Parameters
    ----------
    controller : {"backstepping", "pid"}
    seed : int
        Seeds the initial state (:func:`fishlab.experiment.simulation.initial_state_near`) and the
        camera noise of both trials.
    delta : float or array_like (6,)
        A number is a shift of ``X`` in m (default 1e-12 m); an array is added to the whole
        initial state.
    allocation_options : dict, optional
        Backstepping's allocation options (:class:`fishlab.control.Backstepping`), e.g.
        ``{"tie_break": False}``; default none (the paper's problem with decision 8's tie-break).
    reference : PerturbedPair, optional
        A pair of the same controller, seed, options and trial arguments whose reference trial
        (and history) is reused instead of run again: the same pair with another ``delta``.
    **trial_kwargs
        Passed to :func:`fishlab.experiment.simulation.run_trial` (``duration``, ``loop``,
        ``scaling``, ``plant_model``, ...; not ``initial_state``).

    Returns
    -------
    PerturbedPair
        Backstepping runs as a :class:`fishlab.control.Backstepping` instance built as
        ``run_trial("backstepping", ...)`` builds it (without ``allocation_options`` the same
        trial, bitwise), so that its per-step history is kept.
    """
    if controller not in ("backstepping", "pid"):
        raise ValueError(f"perturbed_pair: controller must be 'backstepping' or 'pid', got {controller!r}")
    if "initial_state" in trial_kwargs:
        raise ValueError("perturbed_pair: the initial state comes from the seed; pass delta instead")
    d = _delta(delta)
    options = dict(allocation_options or {})
    if options and controller != "backstepping":
        raise ValueError("perturbed_pair: allocation_options are backstepping's")
    scaling = None
    if controller == "backstepping":
        scaling = resolve_scaling(trial_kwargs.get("scaling", DEFAULT_SCALING))[0]

    def make():
        if controller != "backstepping":
            return controller
        cfg = trial_kwargs.get("config") or experiment_config()
        robot = trial_kwargs.get("robot") or RobotParams.paper()
        return Backstepping(robot, gains=trial_kwargs.get("gains"), scaling=scaling,
                            solver=trial_kwargs.get("solver", "fast"), sample_time=cfg.control_period,
                            allocation_options=options or None)  # fmt: skip

    trials, histories = [], []
    if reference is not None:
        same = (reference.controller, reference.seed, reference.allocation_options, reference.trial_kwargs)
        if same != (controller, int(seed), options, trial_kwargs):
            raise ValueError("perturbed_pair: the reference pair was run with other settings")
        trials.append(reference.reference)
        if reference.histories is not None:
            histories.append(reference.histories[0])
    for shift in (None, d)[len(trials):]:
        ctrl = make()
        x0 = None if shift is None else trials[0].initial_state + shift
        trials.append(run_trial(ctrl, seed=seed, initial_state=x0, **trial_kwargs))
        if not isinstance(ctrl, str):
            histories.append(ctrl.history_arrays())
    kept = tuple(histories) if histories else None
    actual = trials[1].initial_state - trials[0].initial_state
    return PerturbedPair(controller, int(seed), actual, trials[0], trials[1], kept, scaling, options,
                         dict(trial_kwargs))  # fmt: skip


# --- where and how fast the difference grows ------------------------------------------------------
def command_difference(a: Trial, b: Trial) -> np.ndarray:
    """Per control step, the largest difference of the commands ``(gamma_AR, gamma_AL, zeta_f)``
    of two trials (rad or -), shape (m,)."""
    if a.commands.shape != b.commands.shape or not np.array_equal(a.control_t, b.control_t):
        raise ValueError("command_difference: the trials must have the same control steps")
    return np.max(np.abs(a.commands - b.commands), axis=1) if a.commands.size else np.zeros(0)


def first_divergence(a: Trial, b: Trial, tol: float = 1e-9) -> int | None:
    """Index of the first control step whose commands differ by more than ``tol`` (rad or -), or
    None if no step does."""
    if not (math.isfinite(tol) and tol >= 0):
        raise ValueError(f"first_divergence: tol = {tol!r} must be >= 0")
    idx = np.nonzero(command_difference(a, b) > tol)[0]
    return int(idx[0]) if idx.size else None


def divergence(a: Trial, b: Trial) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(t, position, heading)``: the distance between the two trials' true positions (m) and the
    difference of their true headings (rad) at the camera frames ``t`` (s)."""
    if not np.array_equal(a.t, b.t):
        raise ValueError("divergence: the trials must have the same frame times")
    pos = np.hypot(a.state[:, 0] - b.state[:, 0], a.state[:, 1] - b.state[:, 1])
    return a.t.copy(), pos, np.abs(a.state[:, 2] - b.state[:, 2])


@dataclass(frozen=True)
class GrowthFit:
    """An exponential fit ``d ~ exp(rate t)`` over ``[t_start, t_end]`` (s).

    ``rate`` in 1/s (NaN when the window has fewer than two points); ``doubling_time``
    ``ln 2 / rate`` in s (inf for a rate <= 0); ``d_start``, ``d_end`` the divergence at the ends.
    """

    rate: float
    t_start: float
    t_end: float
    d_start: float
    d_end: float

    @property
    def doubling_time(self) -> float:
        """s; inf when the fit does not grow."""
        return math.log(2.0) / self.rate if self.rate > 0 else math.inf


def growth_window(t, d, floor: float, ceiling: float) -> tuple[int, int]:
    """``(i0, i1)``: the first index where ``d`` reaches ``floor`` (0 if it never does) and the first
    after it where ``d`` reaches ``ceiling`` (the last index if it never does)."""
    t, d = np.asarray(t, dtype=float), np.asarray(d, dtype=float)
    if t.shape != d.shape or t.ndim != 1 or t.size < 1:
        raise ValueError("growth_window: t and d must be 1-D arrays of the same length")
    if not 0 < floor < ceiling:
        raise ValueError(f"growth_window: need 0 < floor < ceiling, got {floor!r}, {ceiling!r}")
    above = np.nonzero(d >= floor)[0]
    i0 = int(above[0]) if above.size else 0
    top = np.nonzero(d[i0:] >= ceiling)[0]
    i1 = i0 + int(top[0]) if top.size else t.size - 1
    return i0, i1


def growth_rate(t, d, floor: float, ceiling: float) -> GrowthFit:
    """Lyapunov-like exponent of a divergence curve: the least-squares slope of ``ln d`` against
    ``t`` over :func:`growth_window` (1/s). Zero values of ``d`` (bitwise equal states) are left out."""
    t, d = np.asarray(t, dtype=float), np.asarray(d, dtype=float)
    i0, i1 = growth_window(t, d, floor, ceiling)
    tt, dd = t[i0 : i1 + 1], d[i0 : i1 + 1]
    ok = dd > 0
    rate = float(np.polyfit(tt[ok], np.log(dd[ok]), 1)[0]) if np.count_nonzero(ok) >= 2 else math.nan
    return GrowthFit(rate, float(t[i0]), float(t[i1]), float(d[i0]), float(d[i1]))


def weighted_norm(x, weights=None) -> np.ndarray:
    """``sqrt(sum_i Q_i x_i^2)`` over the last axis (the square root of a cost (39)); ``weights``
    default ``(Q_x, Q_y, Q_w)`` of ``data/allocation.toml``."""
    w = AllocationSettings.default().weights if weights is None else np.asarray(weights, dtype=float)
    return np.sqrt(np.sum(w * np.asarray(x, dtype=float) ** 2, axis=-1))


def step_differences(pair: PerturbedPair) -> dict[str, np.ndarray]:
    """The two trials' difference through each control step of a backstepping pair.

    Returns ``{key: array (m,)}``: ``t`` (s); ``position`` |dX, dY| of the controller's input (m)
    and ``heading`` its |d psi| (rad); ``v`` the nominal inputs' difference ``|dv|_Q`` (eq. 36)
    and ``u`` the realised inputs' ``|du|_Q`` (eq. 19-21); ``command`` the largest command
    difference (rad or -); ``allocation_gain`` = ``command / v`` (rad per unit of sqrt(39)): how
    much the allocation (39) turns a change of its target into a change of the fins.
    """
    if pair.histories is None:
        raise ValueError("step_differences: needs a backstepping pair (the controller's history)")
    (a, b), (ha, hb) = pair.trials, pair.histories
    n = ha["v"].shape[0]
    if hb["v"].shape[0] != n or a.commands.shape[0] < n:
        raise ValueError("step_differences: the histories do not match the trials")
    # the history has a row per step the controller ran (from the first pose on)
    steps = np.searchsorted(a.control_t, ha["t"])
    xa, xb = a.controller_input[steps], b.controller_input[steps]
    dv = weighted_norm(ha["v"] - hb["v"])
    dc = command_difference(a, b)[steps]
    with np.errstate(divide="ignore", invalid="ignore"):
        gain = np.where(dv > 0, dc / dv, np.nan)
    return {
        "t": ha["t"].copy(),
        "position": np.hypot(xa[:, 0] - xb[:, 0], xa[:, 1] - xb[:, 1]),
        "heading": np.abs(xa[:, 2] - xb[:, 2]),
        "v": dv,
        "u": weighted_norm(ha["u"] - hb["u"]),
        "command": dc,
        "allocation_gain": gain,
    }


def beat_divergence(a: Trial, b: Trial) -> np.ndarray:
    """Per control step ``k``, the largest distance of the two trials' true positions over
    ``[t_k, t_k + t_s]`` (m), shape (m,): the size of the difference the command of step ``k``
    leaves (free of the within-beat wag of :func:`divergence`)."""
    t, pos, _ = divergence(a, b)
    t_s = float(a.info.get("control_period", 1.0))
    out = np.empty(a.control_t.size)
    for k, t_k in enumerate(a.control_t):
        inside = (t >= t_k - 1e-9) & (t <= t_k + t_s + 1e-9)
        out[k] = float(np.max(pos[inside])) if inside.any() else math.nan
    return out


@dataclass(frozen=True)
class GrowthDecomposition:
    """How a pair's difference grew until it saturated, step by step (:func:`growth_decomposition`).

    Attributes
    ----------
    steps : int
        Control steps examined: from the first to the one whose :func:`beat_divergence` first
        reaches the ceiling (or the last).
    kind : tuple of str
        Per step, ``"jump"`` (the allocation jumps between optima: its command along the straight
        line between the two trials' targets changes in one sub-step by at least ``jump_ratio`` of
        the whole change, and the change is at least ``min_change``) or ``"continuous"``.
    growth : ndarray (steps,)
        ``log10`` of the beat divergence's growth over each step (the first step: over the
        initial shift ``|delta|``).
    jump_ratio : ndarray (steps,)
        :func:`allocation_path`'s ratio (NaN where the command change is below ``min_change``).
    t_s : float
        s, the control period.
    """

    steps: int
    kind: tuple[str, ...]
    growth: np.ndarray
    jump_ratio: np.ndarray
    t_s: float

    def decades(self, kind: str) -> float:
        """Total ``log10`` growth over the steps of one kind (``"jump"`` or ``"continuous"``)."""
        return float(sum(g for g, k in zip(self.growth, self.kind, strict=True) if k == kind))

    def count(self, kind: str) -> int:
        """Number of steps of one kind."""
        return sum(k == kind for k in self.kind)

    @property
    def first_jump(self) -> int | None:
        """Index of the first jump, or None."""
        return self.kind.index("jump") if "jump" in self.kind else None

    @property
    def continuous_rate(self) -> float:
        """Mean growth rate over the continuous steps, 1/s (natural log; NaN without any)."""
        n = self.count("continuous")
        return self.decades("continuous") * math.log(10.0) / (n * self.t_s) if n else math.nan


def growth_decomposition(pair: PerturbedPair, ceiling: float = 1e-3, min_change: float = 1e-6,
                         jump_ratio: float = 0.5, n: int = 8) -> GrowthDecomposition:  # fmt: skip
    """Split a backstepping pair's growth into the steps where the allocation (39) jumps between
    optima and those where it changes continuously (:class:`GrowthDecomposition`).

    Each step's command change is tested with :func:`allocation_path` (``n`` sub-steps) between
    the two trials' targets ``v`` where it is at least ``min_change`` (rad or -); smaller changes
    cannot be jumps. The growth of step ``k`` is that of :func:`beat_divergence` from step
    ``k - 1`` to ``k`` (m per m), up to the step where it first reaches ``ceiling`` (m).
    """
    if pair.histories is None:
        raise ValueError("growth_decomposition: needs a backstepping pair (the controller's history)")
    if not (0 < jump_ratio <= 1 and min_change > 0 and ceiling > 0):
        raise ValueError("growth_decomposition: need 0 < jump_ratio <= 1, min_change > 0, ceiling > 0")
    a, b = pair.trials
    ha, hb = pair.histories
    robot = a.info["robot"]
    size = beat_divergence(a, b)
    reached = np.nonzero(size >= ceiling)[0]
    last = int(reached[0]) if reached.size else size.size - 1
    index = {float(t): i for i, t in enumerate(ha["t"])}
    dc = command_difference(a, b)
    kinds, growth, ratios = [], np.empty(last + 1), np.full(last + 1, np.nan)
    before = float(np.max(np.abs(pair.delta[:2]))) or float(np.max(np.abs(pair.delta)))
    for k in range(last + 1):
        kind = "continuous"
        row = index.get(float(a.control_t[k]))
        if dc[k] >= min_change and row is not None:
            _, ratios[k] = allocation_path(ha["v"][row], hb["v"][row], robot, pair.scaling, n,
                                           **pair.allocation_options)  # fmt: skip
            if ratios[k] >= jump_ratio:
                kind = "jump"
        kinds.append(kind)
        growth[k] = math.log10(max(size[k], 1e-300) / max(before, 1e-300))
        before = size[k]
    t_s = float(a.info.get("control_period", 1.0))
    return GrowthDecomposition(last + 1, tuple(kinds), growth, ratios, t_s)


# --- what the allocation decides --------------------------------------------------------------------
@dataclass(frozen=True)
class AllocationDecision:
    """The fast solver's decisions for one target of (39) (``allocate(..., solver="fast")``).

    Attributes
    ----------
    v : ndarray (3,)
        The target (m/s^2, m/s^2, rad/s^2).
    command : ndarray (3,)
        ``(gamma_AR, gamma_AL, zeta_f)`` returned (rad, rad, -), equal to :func:`allocate`'s.
    cost, j_min, band : float
        The returned cost (39), the least cost found and the band's edge
        ``(1 + rel_tol) J_min + abs_tol`` (decision 8; NaN without the tie-break).
    grid_node : tuple (i, j, k)
        The best node of the solver's grid (zeta, right, left amplitude).
    basin_costs : ndarray
        The least cost of every distinct basin the solver polished, ascending.
    gap : float
        ``(J_2 - J_1) / (J_1 + abs_tol)``: the two best distinct basins' relative cost gap (inf
        with one basin).
    basins_in_band : int
        How many distinct basins have their minimum inside the band.
    winner : str
        Where the returned point came from: the first start of the tie-break (in the solver's
        order) whose result lies within ``basin_tol`` of it: ``"minimiser"`` (the least-cost
        point, or the band's edge reached from it), ``"candidate"`` (another basin's minimum,
        walked to the band's edge), ``"profile"`` (a run of the zeta profile inside the band).
    zeta_bound : str
        ``"min"``, ``"max"`` or ``""``: ``zeta_f`` at a bound.
    tie_moved : bool
        The tie-break returned a point other than the minimiser (cost above ``J_min``).
    """

    v: np.ndarray
    command: np.ndarray
    cost: float
    j_min: float
    band: float
    grid_node: tuple[int, int, int]
    basin_costs: np.ndarray
    gap: float
    basins_in_band: int
    winner: str
    zeta_bound: str
    tie_moved: bool


def _distinct(points: np.ndarray, costs: np.ndarray, tol: float) -> tuple[np.ndarray, np.ndarray]:
    """The points (rows) and costs with duplicates (within ``tol`` in every coordinate) removed,
    ascending in cost."""
    order = np.argsort(costs)
    kept: list[int] = []
    for i in order:
        if not any(np.all(np.abs(points[i] - points[j]) <= tol) for j in kept):
            kept.append(int(i))
    return points[kept], costs[kept]


def allocation_decision(v, robot: RobotParams | None = None, scaling=None, basin_tol: float = 1e-3,
                        tie_break: bool = True) -> AllocationDecision:  # fmt: skip
    """Solve (39) for ``v`` with the fast solver and report its decisions (:class:`AllocationDecision`).

    Parameters
    ----------
    v : array_like (3,)
        Target (m/s^2, m/s^2, rad/s^2).
    robot : RobotParams, optional
        Default :meth:`RobotParams.paper`.
    scaling : Scaling or None
        As for :func:`fishlab.control.allocate` (None: K = 1).
    basin_tol : float
        Two polished minima whose ``(gamma_A^2, gamma_A^2, zeta_f)`` agree within this are one basin.
    tie_break : bool
        As for :func:`fishlab.control.allocate`.
    """
    robot = RobotParams.paper() if robot is None else robot
    v = np.array(v, dtype=float)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise ValueError(f"allocation_decision: v must be 3 finite numbers, got {v!r}")
    settings = AllocationSettings.default()
    ctx = problem_context(robot, scaling, robot.gamma0, robot.period)
    trace: dict = {}
    alloc = solve_fast(ctx, v, settings.weights, settings, time.perf_counter(), tie_break, trace=trace)
    cands = trace["candidates"]
    ok = np.isfinite(cands[:, 3])
    _, costs = _distinct(cands[ok, :3], cands[ok, 3], basin_tol)
    band = float(trace.get("band", math.nan))
    gap = (costs[1] - costs[0]) / (costs[0] + settings.tie_abs_tol) if costs.size > 1 else math.inf
    returned = trace["returned"]
    winner = "minimiser"
    for (origin, start), record in zip(trace.get("starts", []), trace.get("per_start", []), strict=True):
        ends = [start] if record["point"] is None else [start, record["point"]]
        if any(np.all(np.abs(np.asarray(e) - returned) <= basin_tol) for e in ends):
            winner = origin
            break
    zeta = alloc.zeta_f
    bound = "min" if zeta <= ctx.zeta_min else "max" if zeta >= ctx.zeta_max else ""
    return AllocationDecision(
        v=v, command=np.array([alloc.gamma_AR, alloc.gamma_AL, alloc.zeta_f]), cost=alloc.cost,
        j_min=float(trace["j_min"]), band=band, grid_node=tuple(int(x) for x in trace["grid_node"]),
        basin_costs=costs, gap=float(gap), basins_in_band=int(np.count_nonzero(costs <= band)),
        winner=winner, zeta_bound=bound,
        tie_moved=not np.allclose(returned, trace["minimiser"], rtol=0.0, atol=1e-12),
    )  # fmt: skip


def decision_switches(pair: PerturbedPair, ignore: Sequence[str] = ("grid_node",)) -> np.ndarray:
    """Per control step of a backstepping pair (shape (m,), aligned with ``control_t``): whether
    the two trials' allocations differ in a decision of :data:`DECISIONS` other than ``ignore``
    (default: any but the grid node, which changes with every small change of the target and
    need not change the answer). False at steps where the controller did not run."""
    if pair.histories is None:
        raise ValueError("decision_switches: needs a backstepping pair (the controller's history)")
    a = pair.reference
    out = np.zeros(a.control_t.size, dtype=bool)
    rows = np.searchsorted(a.control_t, pair.histories[0]["t"])
    if not np.array_equal(pair.histories[0]["t"], pair.histories[1]["t"]):
        raise ValueError("decision_switches: the two trials' controllers ran at different steps")
    for k, da, db in zip(rows, trial_decisions(pair, 0), trial_decisions(pair, 1), strict=True):
        out[k] = bool(set(decision_changes(da, db)) - set(ignore))
    return out


def decision_changes(a: AllocationDecision, b: AllocationDecision) -> tuple[str, ...]:
    """The decisions (:data:`DECISIONS`) in which two allocations differ."""
    return tuple(name for name in DECISIONS if getattr(a, name) != getattr(b, name))


def near_tie_census(decisions: Sequence[AllocationDecision], eps: Sequence[float] = (1e-3, 1e-2, 1e-1)
                    ) -> dict[str, float | dict[float, int]]:  # fmt: skip
    """How many allocations are decided by near-ties.

    Returns ``{"steps": n, "near_ties": {eps: count of gap < eps}, "several_in_band": count with
    two or more basins inside the band (the tie-break, not the cost, chooses the basin),
    "tie_moved": count where the tie-break moved the solution off the minimiser, "zeta_min",
    "zeta_max": counts at a bound}``.
    """
    gaps = np.array([d.gap for d in decisions])
    return {
        "steps": len(decisions),
        "near_ties": {float(e): int(np.count_nonzero(gaps < e)) for e in eps},
        "several_in_band": sum(d.basins_in_band >= 2 for d in decisions),
        "tie_moved": sum(d.tie_moved for d in decisions),
        "zeta_min": sum(d.zeta_bound == "min" for d in decisions),
        "zeta_max": sum(d.zeta_bound == "max" for d in decisions),
    }


def allocation_path(v0, v1, robot: RobotParams | None = None, scaling=None, n: int = 16,
                    **options) -> tuple[np.ndarray, float]:  # fmt: skip
    """The allocation's commands along the straight line from ``v0`` to ``v1``.

    Returns ``(commands (n + 1, 3), jump_ratio)``: the commands at ``v0 + s (v1 - v0)``,
    ``s = 0, 1/n, ..., 1``, and the largest sub-step's command change over the change between the
    ends (largest entry, rad or -): about ``1/n`` for a continuous change, about 1 or more for a
    jump between optima (more when the choice flickers along the line; inf when the ends agree
    but the path does not, 0 when nothing changes). ``options`` go to :func:`allocate` (e.g.
    ``tie_break=False``).
    """
    robot = RobotParams.paper() if robot is None else robot
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ValueError(f"allocation_path: n must be a positive integer, got {n!r}")
    v0, v1 = np.asarray(v0, dtype=float), np.asarray(v1, dtype=float)
    out = np.empty((n + 1, 3))
    for i, s in enumerate(np.linspace(0.0, 1.0, n + 1)):
        al = allocate(v0 + s * (v1 - v0), robot, scaling=scaling, **options)
        out[i] = (al.gamma_AR, al.gamma_AL, al.zeta_f)
    largest = float(np.max(np.abs(np.diff(out, axis=0))))
    ends = float(np.max(np.abs(out[-1] - out[0])))
    if largest == 0.0:
        return out, 0.0
    return out, largest / ends if ends > 0 else math.inf


# --- why the loop amplifies ----------------------------------------------------------------------------
@dataclass(frozen=True)
class InputJacobian:
    """The Jacobian of the averaged inputs (19)-(21) with respect to the command, weighted by
    ``sqrt(Q)`` of (39), over the command's free variables.

    ``matrix`` (3, 3): ``sqrt(Q_i) du_i / dc_j`` (columns of variables at a bound are zero);
    ``singular_values`` of the free columns, descending; ``soft`` and ``stiff``: unit vectors in
    command space (rad, rad, -) along the smallest and largest singular value (``soft`` is the
    valley of (39): the change of the fins the averaged model barely feels); ``free``: which of
    ``(gamma_AR, gamma_AL, zeta_f)`` are off their bounds.
    """

    matrix: np.ndarray
    singular_values: np.ndarray
    soft: np.ndarray
    stiff: np.ndarray
    free: tuple[bool, bool, bool]

    @property
    def condition(self) -> float:
        """Largest over smallest singular value."""
        return float(self.singular_values[0] / self.singular_values[-1])


def input_jacobian(command, robot: RobotParams | None = None, scaling=None,
                   step: float = 1e-6) -> InputJacobian:  # fmt: skip
    """:class:`InputJacobian` at ``command = (gamma_AR, gamma_AL, zeta_f)`` (finite differences of
    the allocation's own inputs, eq. 19-21 times ``scaling``; one-sided next to a bound)."""
    robot = RobotParams.paper() if robot is None else robot
    ctx = problem_context(robot, scaling, robot.gamma0, robot.period)
    c = np.asarray(command, dtype=float)
    lo = np.array([0.0, 0.0, ctx.zeta_min])
    hi = np.array([ctx.amp_max, ctx.amp_max, ctx.zeta_max])
    if c.shape != (3,) or np.any(c < lo - 1e-12) or np.any(c > hi + 1e-12):
        raise ValueError(f"input_jacobian: command {command!r} is outside the bounds of (39)")
    c = np.clip(c, lo, hi)
    free = tuple(bool(lo[i] + 1e-9 < c[i] < hi[i] - 1e-9) for i in range(3))
    if not any(free):
        raise ValueError("input_jacobian: every variable of the command is at a bound")
    sq_w = np.sqrt(AllocationSettings.default().weights)
    J = np.zeros((3, 3))
    for i in np.nonzero(free)[0]:
        e = np.zeros(3)
        e[i] = step
        a, b = np.maximum(c - e, lo), np.minimum(c + e, hi)
        J[:, i] = sq_w * (ctx.inputs(*b)[0] - ctx.inputs(*a)[0]) / (b[i] - a[i])
    cols = np.nonzero(free)[0]
    _, s, vt = np.linalg.svd(J[:, cols])
    soft, stiff = np.zeros(3), np.zeros(3)
    soft[cols], stiff[cols] = vt[-1], vt[0]
    return InputJacobian(J, s, soft, stiff, free)


def beat_response(robot: RobotParams, state, command_a, command_b, scaling=None, model: str = "plant",
                  blade: str = "full") -> float:  # fmt: skip
    """How differently one fin beat moves the body under two commands.

    From ``state`` (6,), one beat with ``command_a`` and one with ``command_b`` (each
    ``(gamma_AR, gamma_AL, zeta_f)``) of the fin-resolved plant (``model="plant"``, eq. 7; fins on
    eq. 9, no walls) or of the averaged model (10) with ``scaling`` (``"averaged"``). Returns the
    difference of the beats' final body velocities ``(v_cx, v_cy, omega_z)`` over ``T_p``, in
    the input units of (39) and its norm ``|.|_Q`` (the same measure for both models; the body's
    damping within the beat makes it smaller than the input difference ``|u_b - u_a|_Q``).
    """
    if model not in ("plant", "averaged"):
        raise ValueError(f"beat_response: model must be 'plant' or 'averaged', got {model!r}")
    x = np.asarray(state, dtype=float)

    def end(c):
        pair = BeatPair(robot.beat(float(c[0]), float(c[2])), robot.beat(float(c[1]), float(c[2])))
        if model == "plant":
            return simulate_plant(robot, [pair], x, blade=blade).x[-1, 3:]
        return simulate_averaged(robot, [pair], x, scaling=scaling).x[-1, 3:]

    return float(weighted_norm((end(command_b) - end(command_a)) / robot.period))


def response_ratio(robot: RobotParams, state, command_a, command_b, scaling=None,
                   step: float = 1e-4) -> float:  # fmt: skip
    """The plant's :func:`beat_response` over the averaged model's for two commands: how much more
    (or less) the fin-resolved plant distinguishes them than the model the allocation (39) uses.

    Commands closer than ``step`` (largest entry, rad or -) are compared as directional
    derivatives along their difference: central differences ``command_a +- step d`` (``d`` the
    difference scaled to a largest entry of 1), one-sided from ``command_a`` where that leaves
    the bounds (tiny differences are below the integrators' resolution, and the central
    difference removes the curvature of the valley, which would dominate a one-sided one).
    """
    a, b = np.asarray(command_a, dtype=float), np.asarray(command_b, dtype=float)
    d = b - a
    size = float(np.max(np.abs(d)))
    if size == 0.0:
        raise ValueError("response_ratio: the two commands are equal")
    if size >= step:
        plant = beat_response(robot, state, a, b, model="plant")
        model = beat_response(robot, state, a, b, scaling=scaling, model="averaged")
        return plant / model if model > 0 else math.inf
    lo = np.array([0.0, 0.0, robot.zeta_min])
    hi = np.array([robot.amplitude_max, robot.amplitude_max, robot.zeta_max])
    up, down = a + step * d / size, a - step * d / size
    inside = [bool(np.all(p >= lo) and np.all(p <= hi)) for p in (up, down)]
    if all(inside):
        ends = (down, up)
    elif inside[0]:
        ends = (a, up)
    elif inside[1]:
        ends = (down, a)
    else:
        raise ValueError("response_ratio: a change of step leaves the bounds either way; use a smaller step")
    plant = beat_response(robot, state, *ends, model="plant")
    model = beat_response(robot, state, *ends, scaling=scaling, model="averaged")
    return plant / model if model > 0 else math.inf


# --- what it means for the spread over seeds ---------------------------------------------------------
def variance_share(reference: Sequence[float], perturbed: Sequence[float]) -> dict[str, float]:
    """How much of a metric's spread over seeds a perturbation alone reproduces.

    With one pair per seed, ``x_a = f(seed) + e_a`` and ``x_b = f(seed) + e_b``, where ``e`` is the
    part a 1e-12 change decides: ``var(e) = mean((x_a - x_b)^2) / 2`` if the two are independent
    draws. Returns ``{"seed_std": std of x_a over seeds (ddof 1), "pair_std": sqrt(var(e)),
    "share": var(e) / var(x_a), "max_change": max |x_a - x_b|, "max_relative": max
    |x_a - x_b| / |x_a|}``. With few seeds the share is a rough estimate and may exceed 1.
    """
    a, b = np.asarray(reference, dtype=float), np.asarray(perturbed, dtype=float)
    if a.shape != b.shape or a.ndim != 1 or a.size < 2:
        raise ValueError("variance_share: two 1-D sequences of the same length (>= 2 seeds)")
    var_e = float(np.mean((a - b) ** 2) / 2.0)
    var_total = float(np.var(a, ddof=1))
    with np.errstate(divide="ignore", invalid="ignore"):
        rel = np.abs(a - b) / np.abs(a)
    return {
        "seed_std": math.sqrt(var_total),
        "pair_std": math.sqrt(var_e),
        "share": var_e / var_total if var_total > 0 else math.nan,
        "max_change": float(np.max(np.abs(a - b))),
        "max_relative": float(np.max(rel)),
    }


def proportionality(small: PerturbedPair, large: PerturbedPair, below: float = 1e-5,
                    until: int | None = None) -> tuple[float, int]:  # fmt: skip
    """Whether two pairs of one seed, with perturbations of different size, diverge in proportion.

    Returns ``(median ratio, steps)``: the median over the control steps before the larger
    pair's :func:`beat_divergence` reaches ``below`` (m), and before step ``until`` (e.g. the
    first jump of the allocation in either pair, :class:`GrowthDecomposition`), of the ratio of
    the two pairs' beat divergences, and how many steps that is. A linear (tangent) growth gives
    the ratio of the perturbations, ``|delta_large| / |delta_small|``; a jump would not.
    """
    if small.seed != large.seed or small.controller != large.controller:
        raise ValueError("proportionality: the pairs must share controller and seed")
    d_small, d_large = beat_divergence(*small.trials), beat_divergence(*large.trials)
    reached = np.nonzero(d_large >= below)[0]
    stop = int(reached[0]) if reached.size else d_large.size
    if until is not None:
        stop = min(stop, int(until))
    ok = d_small[:stop] > 0
    if not ok.any():
        return math.nan, 0
    return float(np.median(d_large[:stop][ok] / d_small[:stop][ok])), int(np.count_nonzero(ok))


def share_interval(reference: Sequence[float], perturbed: Sequence[float], rng: np.random.Generator,
                   n: int = 2000, level: float = 0.95) -> tuple[float, float]:  # fmt: skip
    """Bootstrap ``level`` interval (percentiles) of :func:`variance_share`'s ``share``, resampling
    the seeds (pairs) with ``rng`` (a numpy Generator); resamples of fewer than two distinct seeds
    (no spread to compare with) are skipped. With few seeds the interval is wide."""
    if not isinstance(rng, np.random.Generator):
        raise ValueError("share_interval: rng must be a numpy.random.Generator")
    a, b = np.asarray(reference, dtype=float), np.asarray(perturbed, dtype=float)
    if a.shape != b.shape or a.ndim != 1 or a.size < 2:
        raise ValueError("share_interval: two 1-D sequences of the same length (>= 2 seeds)")
    shares = []
    for _ in range(int(n)):
        i = rng.integers(0, a.size, a.size)
        var_total = float(np.var(a[i], ddof=1))
        if np.unique(i).size >= 2 and var_total > 0:
            shares.append(float(np.mean((a[i] - b[i]) ** 2) / 2.0) / var_total)
    if not shares:
        return math.nan, math.nan
    lo, hi = np.percentile(shares, [50 * (1 - level), 50 * (1 + level)])
    return float(lo), float(hi)


# --- notebook 10's study: rows of its tables ----------------------------------------------------------
#: The metrics notebook 10 compares between the two trials of a pair (keys of ``Trial.metrics()``).
STUDY_METRICS = ("position_error_m", "orientation_error_deg", "steady_state_orientation_error_deg", "effort")


def metric_rows(pairs: Sequence[PerturbedPair], keys: Sequence[str] = STUDY_METRICS) -> list[dict]:
    """One row per pair: ``controller``, ``seed``, and per metric ``key`` of ``Trial.metrics()`` its
    value in both trials (``key``, ``key + "_perturbed"``) and the change (``key + "_change"``,
    perturbed minus reference, in the metric's unit)."""
    rows = []
    for pair in pairs:
        ma, mb = pair.reference.metrics(), pair.perturbed.metrics()
        row = {"controller": pair.controller, "seed": pair.seed}
        for key in keys:
            row[key], row[f"{key}_perturbed"], row[f"{key}_change"] = ma[key], mb[key], mb[key] - ma[key]
        rows.append(row)
    return rows


def spread_rows(pairs: Sequence[PerturbedPair], keys: Sequence[str] = STUDY_METRICS,
                rng: np.random.Generator | None = None) -> list[dict]:  # fmt: skip
    """Per controller and metric, :func:`variance_share` over the pairs (one per seed): ``controller``,
    ``metric``, ``seeds``, the keys of :func:`variance_share` and, with ``rng``, ``share_low`` and
    ``share_high`` (:func:`share_interval`, 95 %)."""
    rows = []
    for controller in dict.fromkeys(p.controller for p in pairs):
        mine = [p for p in pairs if p.controller == controller]
        for key in keys:
            a = [p.reference.metrics()[key] for p in mine]
            b = [p.perturbed.metrics()[key] for p in mine]
            row = {"controller": controller, "metric": key, "seeds": len(mine), **variance_share(a, b)}
            if rng is not None:
                row["share_low"], row["share_high"] = share_interval(a, b, rng)
            rows.append(row)
    return rows


def first_to_reach(pairs: Sequence[PerturbedPair], level: float) -> PerturbedPair:
    """The pair whose position divergence first reaches ``level`` (m); if none does, the one with
    the largest divergence at the end."""
    if not pairs:
        raise ValueError("first_to_reach: no pairs")
    best, best_t, best_end = None, math.inf, -math.inf
    for pair in pairs:
        t, pos, _ = divergence(*pair.trials)
        hit = np.nonzero(pos >= level)[0]
        t_hit = float(t[hit[0]]) if hit.size else math.inf
        if t_hit < best_t or (t_hit == best_t == math.inf and pos[-1] > best_end):
            best, best_t, best_end = pair, t_hit, float(pos[-1])
    return best


def trial_decisions(pair: PerturbedPair, which: int = 0) -> list[AllocationDecision]:
    """:func:`allocation_decision` of every control step's target ``v`` of one trial of a
    backstepping pair (0: the reference, 1: the perturbed trial), with the pair's scaling and
    tie-break setting."""
    if pair.histories is None:
        raise ValueError("trial_decisions: needs a backstepping pair (the controller's history)")
    robot = pair.trials[which].info["robot"]
    tie = bool(pair.allocation_options.get("tie_break", True))
    return [allocation_decision(v, robot, pair.scaling, tie_break=tie) for v in pair.histories[which]["v"]]


def first_divergence_row(pair: PerturbedPair, tol: float = 1e-9) -> dict:
    """What the allocation (39) does at a backstepping pair's :func:`first_divergence` step.

    Keys: ``seed``, ``step`` (None if the commands never differ by more than ``tol``; the other
    entries are then NaN or empty), ``t`` (s), ``position`` and ``v``, ``command`` of
    :func:`step_differences` at that step, ``changed`` (:func:`decision_changes`), ``gap``
    (the reference trial's :attr:`AllocationDecision.gap`), ``zeta_bound``, ``soft_share`` (the
    share of the command difference along :attr:`InputJacobian.soft`) and ``condition``.
    """
    a, b = pair.trials
    k = first_divergence(a, b, tol)
    row = {"seed": pair.seed, "step": k, "t": math.nan, "position": math.nan, "v": math.nan,
           "command": math.nan, "changed": (), "gap": math.nan, "zeta_bound": "", "soft_share": math.nan,
           "condition": math.nan}  # fmt: skip
    if k is None:
        return row
    diff = step_differences(pair)
    i = int(np.searchsorted(diff["t"], a.control_t[k]))
    robot = a.info["robot"]
    tie = bool(pair.allocation_options.get("tie_break", True))
    da = allocation_decision(pair.histories[0]["v"][i], robot, pair.scaling, tie_break=tie)
    db = allocation_decision(pair.histories[1]["v"][i], robot, pair.scaling, tie_break=tie)
    jac = input_jacobian(a.commands[k], robot, pair.scaling)
    dc = b.commands[k] - a.commands[k]
    row.update(t=float(a.control_t[k]), position=float(diff["position"][i]), v=float(diff["v"][i]),
               command=float(diff["command"][i]), changed=decision_changes(da, db), gap=da.gap,
               zeta_bound=da.zeta_bound, soft_share=float(abs(jac.soft @ dc) / np.linalg.norm(dc)),
               condition=jac.condition)  # fmt: skip
    return row


def growth_row(pair: PerturbedPair, floor: float = 1e-9, ceiling: float = 1e-4, saturation: float = 1e-3,
               **decomposition) -> tuple[dict, GrowthDecomposition]:  # fmt: skip
    """A backstepping pair's growth: the exponential fit of its position divergence between
    ``floor`` and ``ceiling`` (m, :func:`growth_rate`) and :func:`growth_decomposition` up to
    ``saturation`` (m). Keys: ``seed``, ``first_divergence`` (step), ``rate`` (1/s),
    ``doubling_time`` (s), ``fit_from``, ``fit_to`` (s), ``steps``, ``continuous_decades``,
    ``jump_decades``, ``jumps``, ``first_jump`` (step or None), ``at_first_jump`` (the beat
    divergence before it, m), ``continuous_rate`` (1/s), ``final`` (the divergence at the end, m)."""
    a, b = pair.trials
    t, pos, _ = divergence(a, b)
    fit = growth_rate(t, pos, floor, ceiling)
    dec = growth_decomposition(pair, ceiling=saturation, **decomposition)
    size = beat_divergence(a, b)
    j = dec.first_jump
    before_jump = math.nan if j is None else float(size[j - 1] if j > 0 else np.max(np.abs(pair.delta)))
    row = {
        "seed": pair.seed, "first_divergence": first_divergence(a, b), "rate": fit.rate,
        "doubling_time": fit.doubling_time, "fit_from": fit.t_start, "fit_to": fit.t_end, "steps": dec.steps,
        "continuous_decades": dec.decades("continuous"), "jump_decades": dec.decades("jump"),
        "jumps": dec.count("jump"), "first_jump": j,
        "at_first_jump": before_jump,
        "continuous_rate": dec.continuous_rate, "final": float(pos[-1]),
    }  # fmt: skip
    return row, dec


def valley_analysis(pair: PerturbedPair, last_step: int | None = None,
                    step: float = 1e-4) -> dict[str, np.ndarray]:  # fmt: skip
    """Along the valley of (39), step by step, for the steps of a backstepping pair whose commands
    differ (up to ``last_step``, default all).

    Keys (arrays over those steps): ``step``; ``soft_share`` of the command difference along
    :attr:`InputJacobian.soft` at the reference trial's command; ``condition`` of the inputs'
    Jacobian there; ``soft_ratio`` and ``stiff_ratio``, :func:`response_ratio` of a change of
    ``step`` along the soft and the stiff direction (from the reference trial's true state at the
    step); ``command_ratio``, :func:`response_ratio` of the two trials' commands themselves.
    """
    a, b = pair.trials
    robot = a.info["robot"]
    dc = command_difference(a, b)
    last = dc.size - 1 if last_step is None else min(int(last_step), dc.size - 1)
    out: dict[str, list] = {k: [] for k in ("step", "soft_share", "condition", "soft_ratio", "stiff_ratio",
                                            "command_ratio")}  # fmt: skip
    for k in range(last + 1):
        if dc[k] == 0.0:
            continue
        c = a.commands[k]
        try:
            jac = input_jacobian(c, robot, pair.scaling)
        except ValueError:  # every variable at a bound: no valley to move along
            continue
        x = a.state[int(np.searchsorted(a.t, a.control_t[k] - 1e-9))]
        d = b.commands[k] - c
        out["step"].append(k)
        out["soft_share"].append(float(abs(jac.soft @ d) / np.linalg.norm(d)))
        out["condition"].append(jac.condition)
        for name, direction in (("soft_ratio", jac.soft), ("stiff_ratio", jac.stiff)):
            out[name].append(response_ratio(robot, x, c, c + 1e-3 * step * direction, pair.scaling, step))
        out["command_ratio"].append(response_ratio(robot, x, c, b.commands[k], pair.scaling, step))
    return {k: np.array(v) for k, v in out.items()}
