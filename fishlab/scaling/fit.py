"""Scaling values, regression and evaluation (steps 2-3 of the identification) and the fitted model.

:func:`point_factors` solves the averaged model's equilibrium for ``K`` at one run,
:func:`fit_scaling` the weighted linear least squares over all runs (features :data:`FEATURES`),
:class:`IdentifiedScaling` the fitted functions (a :class:`fishlab.model.Scaling`);
:func:`evaluate_fit`, :func:`compare_trajectories` and friends measure how well they do.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import root

from fishlab.fins import averaged_fin_forces, side_sign
from fishlab.model import BeatPair, body_terms, fin_inputs, simulate_averaged, simulate_plant
from fishlab.params import FinBeat, ParameterError, RobotParams
from fishlab.scaling.steady import ScalingGrid, SteadyState, default_grid, plant_steady_state, steady_state

__all__ = ["FEATURES", "COMPONENTS", "PointFactors", "ScalingRun", "ScalingFit", "IdentifiedScaling",
           "point_factors", "feature_vector", "fin_regressors", "fit_scaling", "evaluate_fit",
           "averaged_equilibrium", "identify_scaling", "point_values", "TrajectoryComparison",
           "compare_trajectories", "validation_pairs", "robot_at_bias"]  # fmt: skip

#: Regression terms of every scaling function, in ``x = gamma_A / gamma_A,max`` (0..1) and
#: ``s = ln(zeta) / ln(zeta_max)`` (-1..1; negative = backward thrust). ``|s|`` lets ``K`` fall
#: towards ``zeta = 1`` symmetrically, ``s`` and ``x*s`` let forward and backward strokes differ.
FEATURES: tuple[str, ...] = ("1", "x", "x^2", "s", "|s|", "x*s", "x*|s|", "s^2")

#: Names of the three scaling functions (eq. 10), in the order of :meth:`Scaling.factors`.
COMPONENTS: tuple[str, ...] = ("K_fx", "K_fy", "K_m")

_GAMMA_TOL = 1e-9  # rad: tolerance on bounds and on the bias/period the scaling was identified at


# --- point values of the scaling ------------------------------------------------------------------
@dataclass(frozen=True)
class PointFactors:
    """Scaling values of one run; ``None`` where the run does not excite that component."""

    K_fx: float | None
    K_fy: float | None
    K_m: float | None

    def as_tuple(self) -> tuple[float | None, float | None, float | None]:
        """``(K_fx, K_fy, K_m)``."""
        return (self.K_fx, self.K_fy, self.K_m)


def _forces(beat: FinBeat, robot: RobotParams, side: str) -> np.ndarray:
    return np.array(averaged_fin_forces(beat, robot, side))


def point_factors(robot: RobotParams, pair: BeatPair, velocity, rel_tol: float = 1e-9) -> PointFactors:
    """Scaling values making ``velocity`` the averaged model's equilibrium, eq. (10).

    Solves ``f(v_bar) + K * (fbar_R + fbar_L) = 0`` for ``K`` component-wise (eq. 8, 11-13).
    Valid when one ``K`` serves both fins: one fin still (single-fin run, all three components)
    or both fins beating identically (only ``K_fx``: ``f_y`` and ``tau`` cancel).

    Parameters
    ----------
    velocity : (v_cx, v_cy, omega_z)
        The plant's cycle-averaged steady velocity (m/s, m/s, rad/s).
    rel_tol : float
        A component whose summed averaged force is below ``rel_tol`` times the largest single-fin
        force of that component is not excited and is returned as ``None``.

    Raises
    ------
    ValueError
        If both fins move with different patterns (then each fin has its own ``K``; use
        :func:`fit_scaling`), or on a non-finite velocity.
    """
    v = np.asarray(velocity, dtype=float)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise ValueError("point_factors: velocity must be 3 finite numbers")
    if not (pair.right.still or pair.left.still or pair.right == pair.left):
        raise ValueError("point_factors: both fins active with different patterns; K is not unique")
    fR, fL = _forces(pair.right, robot, "right"), _forces(pair.left, robot, "left")
    total = fR + fL
    scale = np.maximum(np.abs(fR), np.abs(fL))
    f = np.array(body_terms(*v, robot), dtype=float)
    out = []
    for k in range(3):
        if scale[k] == 0.0 or abs(total[k]) <= rel_tol * scale[k]:
            out.append(None)
        else:
            out.append(float(-f[k] / total[k]))
    return PointFactors(*out)


# --- regression -----------------------------------------------------------------------------------
def feature_vector(gammaA: float, zeta: float, robot: RobotParams) -> np.ndarray:
    """Regression terms :data:`FEATURES` of one fin's pattern (``gammaA`` in rad)."""
    x = gammaA / robot.amplitude_max
    s = math.log(zeta) / math.log(robot.zeta_max)
    return np.array([1.0, x, x * x, s, abs(s), x * s, x * abs(s), s * s])


def fin_regressors(pair: BeatPair, robot: RobotParams) -> np.ndarray:
    """Rows of the linear equilibrium equations of one run, shape (3, n_features).

    Row ``k`` times the coefficients of component ``k`` is ``sum_fins K_k(p_fin) fbar_k(p_fin)``.
    """
    rows = np.zeros((3, len(FEATURES)))
    for beat, side in ((pair.right, "right"), (pair.left, "left")):
        if beat.still:
            continue
        rows += np.outer(_forces(beat, robot, side), feature_vector(beat.gammaA, beat.zeta, robot))
    return rows


@dataclass(frozen=True)
class ScalingRun:
    """One identification run: a fin-beat pair and the plant's cycle-averaged steady state."""

    pair: BeatPair
    steady: SteadyState

    @property
    def kind(self) -> str:
        """``"single"`` (left fin still), ``"symmetric"`` (equal fins) or ``"unequal"``."""
        if self.pair.left.still:
            return "single"
        return "symmetric" if self.pair.left == self.pair.right else "unequal"


def _run_arrays(runs: Sequence[ScalingRun], robot: RobotParams):
    A = np.stack([fin_regressors(r.pair, robot) for r in runs])  # (n, 3, p)
    rhs = np.stack([-np.array(body_terms(*r.steady.velocity, robot)) for r in runs])  # (n, 3)
    scale = np.stack(
        [
            np.sqrt(_forces(r.pair.right, robot, "right") ** 2 + _forces(r.pair.left, robot, "left") ** 2)
            for r in runs
        ]
    )  # (n, 3): force magnitude of the run's fins
    return A, rhs, scale


@dataclass(frozen=True)
class ScalingFit:
    """Result of :func:`fit_scaling`.

    Attributes
    ----------
    coefficients : ndarray, shape (3, n_features)
        Rows ``K_fx, K_fy, K_m``; columns :data:`FEATURES`.
    floors : ndarray, shape (3,)
        Force floors of the row weights (m/s^2, m/s^2, rad/s^2).
    floor_fraction : float
        The floors as a fraction of each component's largest run force.
    """

    coefficients: np.ndarray
    floors: np.ndarray
    floor_fraction: float

    def scaling(self, robot: RobotParams, source: str = "<fit>") -> IdentifiedScaling:
        """The fitted functions as an :class:`IdentifiedScaling` valid for ``robot``'s fin range."""
        return IdentifiedScaling.from_coefficients(self.coefficients, robot, source=source)


def fit_scaling(runs: Sequence[ScalingRun], robot: RobotParams, floor_fraction: float = 0.1) -> ScalingFit:
    """Weighted linear least squares of the scaling coefficients (see the module docstring).

    Parameters
    ----------
    runs : sequence of ScalingRun
    robot : RobotParams
    floor_fraction : float
        Row ``i`` of component ``k`` is divided by ``max(|fbar_ik|, floor_fraction * max_i |fbar_ik|)``:
        relative (``K``-error) weighting for well-excited runs, absolute (acceleration) weighting
        for the weakly excited ones near ``zeta = 1`` or small ``gamma_A``. In (0, 1].

    Returns
    -------
    ScalingFit
    """
    if len(runs) < len(FEATURES):
        raise ValueError(f"fit_scaling: need at least {len(FEATURES)} runs, got {len(runs)}")
    if not 0 < floor_fraction <= 1:
        raise ValueError("fit_scaling: floor_fraction must be in (0, 1]")
    A, rhs, scale = _run_arrays(runs, robot)
    floors = floor_fraction * scale.max(axis=0)
    coef = np.zeros((3, len(FEATURES)))
    for k in range(3):
        w = 1.0 / np.maximum(scale[:, k], floors[k])
        Ak = A[:, k, :] * w[:, None]
        bk = rhs[:, k] * w
        keep = np.any(Ak != 0.0, axis=1)
        sol, *_ = np.linalg.lstsq(Ak[keep], bk[keep], rcond=None)
        coef[k] = sol
    return ScalingFit(coef, floors, floor_fraction)


def averaged_equilibrium(robot: RobotParams, pair: BeatPair, scaling=None, guess=None) -> np.ndarray:
    """Constant-velocity steady state of the averaged model (10): ``f(v) + u = 0``.

    ``u`` from :func:`fishlab.model.fin_inputs` (``scaling=None``: K = 1). ``guess`` is the start
    of the root search (default: rest). Returns ``(v_cx, v_cy, omega_z)``; raises ``RuntimeError``
    if the root search fails.
    """
    u = fin_inputs(pair, robot, scaling)
    x0 = np.zeros(3) if guess is None else np.asarray(guess, dtype=float)

    def residual(v):
        return np.array(body_terms(*v, robot)) + u

    # hybr (Powell) first; Levenberg-Marquardt where the Jacobian is singular (omega = 0 in
    # symmetric runs: d(omega|omega|)/d omega = 0 there)
    message = ""
    starts = [x0]
    for attempt in range(2):
        for start in starts:
            for method in ("hybr", "lm"):
                sol = root(residual, start, method=method, options={"xtol": 1e-14})
                if np.max(np.abs(residual(sol.x))) <= 1e-11:
                    return sol.x
                message = sol.message
        if attempt == 0:
            # fall back on time-marching the (stable) averaged model, then polish
            march = steady_state(
                robot, pair, functools.partial(simulate_averaged, scaling=scaling), tol=1e-9, max_beats=5000
            )
            starts = [march.velocity]
    raise RuntimeError(f"averaged_equilibrium: root search failed for {pair} ({message})")


def evaluate_fit(runs: Sequence[ScalingRun], robot: RobotParams, scaling) -> dict[str, float]:
    """Fit statistics of ``scaling`` on ``runs``.

    Parameters
    ----------
    runs : sequence of ScalingRun
    robot : RobotParams
    scaling : Scaling
        Any :class:`fishlab.model.Scaling` (e.g. an :class:`IdentifiedScaling`, or
        :class:`fishlab.model.UnitScaling` for the unscaled model).

    Returns
    -------
    dict
        For each component ``K_fx, K_fy, K_m``: ``<K>_r2``, the share of the variance of the plant's
        steady fin force ``-f_k(v_bar)`` (eq. 8 at the cycle-averaged velocity) that the scaled
        averaged force ``sum_fins K fbar`` explains (1 is perfect, <= 0 no better than a
        constant); ``<K>_rms``, the RMS error of ``K`` against the point values of
        :func:`point_factors` (single-fin and symmetric runs whose ``|fbar|`` is above 10 % of the
        largest: away from ``zeta = 1``; absent when no run qualifies). Then the averaged model's
        equilibrium against the plant's cycle-averaged velocity: ``speed_nrmse`` (RMS
        ``|v_model - v_plant|`` over RMS ``|v_plant|``, planar velocity), ``omega_nrmse`` (same for
        ``omega_z``), ``omega_rms`` (rad/s) and ``n_runs``.
    """
    A, rhs, scale = _run_arrays(runs, robot)
    pred = np.zeros_like(rhs)
    for i, run in enumerate(runs):
        for beat, side in ((run.pair.right, "right"), (run.pair.left, "left")):
            if not beat.still:
                pred[i] += np.array(scaling.factors(beat, side)) * _forces(beat, robot, side)
    stats: dict[str, float] = {}
    floors = 0.1 * scale.max(axis=0)
    for k, name in enumerate(COMPONENTS):
        used = np.any(A[:, k, :] != 0, axis=1)
        y, yhat = rhs[used, k], pred[used, k]
        stats[f"{name}_r2"] = float(1.0 - np.sum((y - yhat) ** 2) / np.sum((y - y.mean()) ** 2))
        errs = []
        for i, run in enumerate(runs):
            if run.kind == "unequal" or scale[i, k] < floors[k]:
                continue
            point = point_factors(robot, run.pair, run.steady.velocity).as_tuple()[k]
            if point is not None:
                errs.append(scaling.factors(run.pair.right, "right")[k] - point)
        if errs:  # absent when no run has a point value for this component (e.g. only unequal runs)
            stats[f"{name}_rms"] = float(np.sqrt(np.mean(np.square(errs))))
    dv, vp, dw, wp = [], [], [], []
    for run in runs:
        v = averaged_equilibrium(robot, run.pair, scaling, guess=run.steady.velocity)
        dv.append(np.hypot(*(v[:2] - run.steady.velocity[:2])))
        vp.append(np.hypot(*run.steady.velocity[:2]))
        dw.append(v[2] - run.steady.velocity[2])
        wp.append(run.steady.velocity[2])

    def rms(a):
        return float(np.sqrt(np.mean(np.square(a))))

    stats["speed_nrmse"] = rms(dv) / rms(vp)
    stats["omega_nrmse"] = rms(dw) / rms(wp)
    stats["omega_rms"] = rms(dw)
    stats["n_runs"] = float(len(runs))
    return stats


# --- the identified scaling -----------------------------------------------------------------------
@dataclass(frozen=True)
class IdentifiedScaling:
    """Identified scaling functions, implementing :class:`fishlab.model.Scaling`.

    ``K_c(gamma_A, zeta) = sum_j coef[c][j] * FEATURES[j](x, s)`` with ``x = gamma_A / gamma_A,max``
    and ``s = ln(zeta) / ln(zeta_max)``. The left fin uses the same ``K`` as the right (the mirror
    symmetry of decision 2 is already in :func:`fishlab.fins.averaged_fin_forces`).

    Attributes
    ----------
    coefficients : tuple of tuple of float
        Three rows (``K_fx, K_fy, K_m``) of ``len(FEATURES)`` numbers.
    gamma0 : float
        Bias (rad) the functions were identified at; other biases are rejected.
    period : float
        Fin-beat period (s) they were identified at.
    amplitude_max, zeta_min, zeta_max : float
        Validity box (rad, -, -); patterns outside are rejected.
    source : str
        Where the values came from (file path).
    """

    coefficients: tuple[tuple[float, ...], ...]
    gamma0: float
    period: float
    amplitude_max: float
    zeta_min: float
    zeta_max: float
    source: str = "<IdentifiedScaling>"
    _coef: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        coef = np.array(self.coefficients, dtype=float)
        if coef.shape != (3, len(FEATURES)) or not np.all(np.isfinite(coef)):
            raise ParameterError(
                f"{self.source}: coefficients must be 3 rows of {len(FEATURES)} finite numbers "
                f"(one per term of {FEATURES}), got shape {coef.shape}"
            )
        for name in ("gamma0", "period", "amplitude_max", "zeta_min", "zeta_max"):
            value = getattr(self, name)
            if not math.isfinite(value) or value <= 0:
                raise ParameterError(f"{self.source}: {name} = {value!r} must be a finite number > 0")
        if not self.zeta_min < 1.0 < self.zeta_max:
            raise ParameterError(f"{self.source}: need zeta_min < 1 < zeta_max")
        coef.setflags(write=False)
        object.__setattr__(self, "_coef", coef)

    @classmethod
    def from_coefficients(cls, coefficients, robot: RobotParams, source: str = "<fit>") -> IdentifiedScaling:
        """Wrap a (3, n_features) array for ``robot``'s bias, period and fin range."""
        rows = tuple(tuple(float(c) for c in row) for row in np.asarray(coefficients, dtype=float))
        return cls(
            rows, robot.gamma0, robot.period, robot.amplitude_max, robot.zeta_min, robot.zeta_max, source
        )

    def with_unit(self, *components: str) -> IdentifiedScaling:
        """This scaling with the named components (of :data:`COMPONENTS`) replaced by ``K = 1``.

        ``K = 1`` is the constant feature alone, so the result is an :class:`IdentifiedScaling`
        with the same validity box (the allocation evaluates it in closed form). E.g.
        ``default_scaling().with_unit("K_m")``: the identified force scalings with the printed
        moment (13), see the scaling section of the allocation's design record.
        """
        unknown = [c for c in components if c not in COMPONENTS]
        if unknown or not components:
            raise ValueError(f"with_unit: components must be some of {COMPONENTS}, got {components!r}")
        one = (1.0,) + (0.0,) * (len(FEATURES) - 1)
        rows = tuple(one if name in components else row for name, row in zip(COMPONENTS, self.coefficients,
                                                                               strict=True))  # fmt: skip
        source = f"{self.source} with {', '.join(components)} = 1"
        return dataclasses.replace(self, coefficients=rows, source=source)

    def coefficient(self, component: int, term: int) -> float:
        """Coefficient of term ``term`` (index into :data:`FEATURES`) of component 0, 1, 2."""
        return float(self._coef[component, term])

    def check_beat(self, beat: FinBeat) -> None:
        """Raise ``ValueError`` unless ``beat`` lies in the identified box."""
        if not isinstance(beat, FinBeat):
            raise ValueError(f"IdentifiedScaling: beat must be a FinBeat, got {type(beat).__name__}")
        if abs(beat.gamma0 - self.gamma0) > 1e-6:
            raise ValueError(
                f"IdentifiedScaling ({self.source}): identified at gamma0 = "
                f"{math.degrees(self.gamma0):g} deg, beat has gamma0 = {math.degrees(beat.gamma0):g} deg; "
                "re-identify with fishlab.scaling.identify_scaling(robot)"
            )
        if abs(beat.period - self.period) > 1e-9:
            raise ValueError(
                f"IdentifiedScaling ({self.source}): identified at period {self.period:g} s, "
                f"beat has {beat.period:g} s"
            )
        if beat.gammaA > self.amplitude_max + _GAMMA_TOL:
            raise ValueError(
                f"IdentifiedScaling ({self.source}): gammaA = {math.degrees(beat.gammaA):g} deg beyond "
                f"the identified range [0, {math.degrees(self.amplitude_max):g}] deg"
            )
        if not self.zeta_min - 1e-9 <= beat.zeta <= self.zeta_max + 1e-9:
            raise ValueError(
                f"IdentifiedScaling ({self.source}): zeta = {beat.zeta:g} outside the identified range "
                f"[{self.zeta_min:g}, {self.zeta_max:g}]"
            )

    def values(self, gammaA, zeta) -> np.ndarray:
        """``(K_fx, K_fy, K_m)`` on arrays of ``gammaA`` (rad) and ``zeta``; shape ``(3, ...)``.

        No bounds check (for plots over the validity box); use :meth:`factors` in models.
        """
        gA, z = np.broadcast_arrays(np.asarray(gammaA, dtype=float), np.asarray(zeta, dtype=float))
        if not (np.all(np.isfinite(gA)) and np.all(np.isfinite(z)) and np.all(z > 0)):
            raise ValueError("IdentifiedScaling.values: gammaA must be finite and zeta finite > 0")
        x = gA / self.amplitude_max
        s = np.log(z) / math.log(self.zeta_max)
        terms = np.stack([np.ones_like(x), x, x * x, s, np.abs(s), x * s, x * np.abs(s), s * s])
        return np.tensordot(self._coef, terms, axes=(1, 0))

    def factors(self, beat: FinBeat, side: str) -> tuple[float, float, float]:
        """``(K_fx, K_fy, K_m)`` of eq. (10) for one fin's beat (same for both sides)."""
        side_sign(side)
        self.check_beat(beat)
        # scalar path (called per node by the allocation): the same terms as values()
        x = min(beat.gammaA, self.amplitude_max) / self.amplitude_max
        s = math.log(beat.zeta) / math.log(self.zeta_max)
        terms = (1.0, x, x * x, s, abs(s), x * s, x * abs(s), s * s)
        c = self.coefficients
        return (
            math.fsum(a * t for a, t in zip(c[0], terms, strict=True)),
            math.fsum(a * t for a, t in zip(c[1], terms, strict=True)),
            math.fsum(a * t for a, t in zip(c[2], terms, strict=True)),
        )


# --- identification end to end --------------------------------------------------------------------
def identify_scaling(
    robot: RobotParams, grid: ScalingGrid | None = None, tol: float = 1e-7, floor_fraction: float = 0.1,
    progress: bool = False,
) -> tuple[ScalingFit, list[ScalingRun]]:
    """Steady states of the plant over ``grid`` (default :func:`default_grid`) and the fit.

    Returns the fit and the runs (deterministic: same inputs, same numbers). ``progress``: a
    progress bar over the plant runs on stderr.
    """
    grid = default_grid(robot) if grid is None else grid
    runs = [ScalingRun(p, plant_steady_state(robot, p, tol))
            for p in _progress(grid.pairs(robot), progress, "scaling: plant runs (fit grid)")]  # fmt: skip
    return fit_scaling(runs, robot, floor_fraction), runs


def _progress(items, show: bool, what: str):
    """``items``, with a tqdm bar on stderr when ``show``."""
    if not show:
        return items
    from tqdm.auto import tqdm

    return tqdm(list(items), desc=what, unit="run")


def point_values(runs: Sequence[ScalingRun], robot: RobotParams) -> dict[str, np.ndarray]:
    """Point values of the scaling (:func:`point_factors`) of the single-fin and symmetric runs.

    Returns
    -------
    dict of ndarray, one entry per run
        ``gammaA`` (rad), ``zeta``, ``symmetric`` (bool), ``K`` (shape (n, 3), NaN where the run
        does not excite the component; for plotting only), ``weak`` (shape (n, 3), True where the
        run's ``|fbar|`` is below the fit's 10 % floor, i.e. near ``zeta = 1`` or small amplitude).
    """
    chosen = [r for r in runs if r.kind != "unequal"]
    if not chosen:
        raise ValueError("point_values: no single-fin or symmetric runs")
    _, _, scale = _run_arrays(chosen, robot)
    _, _, scale_all = _run_arrays(runs, robot)
    K = np.full((len(chosen), 3), np.nan)
    for i, run in enumerate(chosen):
        for k, value in enumerate(point_factors(robot, run.pair, run.steady.velocity).as_tuple()):
            if value is not None:
                K[i, k] = value
    return {
        "gammaA": np.array([r.pair.right.gammaA for r in chosen]),
        "zeta": np.array([r.pair.right.zeta for r in chosen]),
        "symmetric": np.array([r.kind == "symmetric" for r in chosen]),
        "K": K,
        "weak": scale < 0.1 * scale_all.max(axis=0),
    }


# --- validation and sensitivity -------------------------------------------------------------------
@dataclass(frozen=True)
class TrajectoryComparison:
    """Plant vs averaged model (K = 1) vs averaged model (identified K) for one held pattern.

    Attributes
    ----------
    t : ndarray
        Sample times in s (one per beat start, from 0 to the duration).
    plant, unit, identified : ndarray, shape (n, 6)
        States at ``t`` of the plant, the averaged model with K = 1, and with the scaling.
    error_unit, error_identified : ndarray, shape (n,)
        Planar position error (m) of each averaged model against the plant.
    """

    t: np.ndarray
    plant: np.ndarray
    unit: np.ndarray
    identified: np.ndarray
    error_unit: np.ndarray
    error_identified: np.ndarray

    @property
    def rms_unit(self) -> float:
        """RMS position error (m) of the K = 1 model."""
        return float(np.sqrt(np.mean(self.error_unit**2)))

    @property
    def rms_identified(self) -> float:
        """RMS position error (m) of the identified model."""
        return float(np.sqrt(np.mean(self.error_identified**2)))

    @property
    def ratio(self) -> float:
        """``rms_identified / rms_unit``."""
        return self.rms_identified / self.rms_unit


def compare_trajectories(
    robot: RobotParams, pair: BeatPair, scaling, duration: float = 60.0, samples_per_beat: int = 4
) -> TrajectoryComparison:
    """Simulate ``pair`` held for ``duration`` s from rest in the plant and both averaged models.

    Positions are compared at ``samples_per_beat`` instants per beat (the plant's within-beat
    wobble is part of the error).
    """
    n = round(duration / pair.period)
    if n < 1 or abs(n * pair.period - duration) > 1e-9:
        raise ValueError("compare_trajectories: duration must be a positive multiple of the period")
    beats = [pair] * n
    x0 = np.zeros(6)
    t = np.linspace(0.0, duration, n * samples_per_beat + 1)
    plant = simulate_plant(robot, beats, x0).at(t)
    unit = simulate_averaged(robot, beats, x0).at(t)
    ident = simulate_averaged(robot, beats, x0, scaling=scaling).at(t)
    e1 = np.hypot(unit[:, 0] - plant[:, 0], unit[:, 1] - plant[:, 1])
    e2 = np.hypot(ident[:, 0] - plant[:, 0], ident[:, 1] - plant[:, 1])
    return TrajectoryComparison(t, plant, unit, ident, e1, e2)


def validation_pairs(robot: RobotParams) -> list[BeatPair]:
    """Held-out patterns for the trajectory validation (off the identification grid).

    Single-fin turning, symmetric, and unequal two-fin runs, forward and backward, on both sides.
    """
    deg = math.radians
    scale = robot.amplitude_max / deg(40.0)
    spec = [(30, 0, 2.6), (17.5, 0, 0.42), (37.5, 37.5, 0.42), (22.5, 22.5, 2.0), (35, 10, 2.6),
            (27.5, 7, 1.7), (40, 20, 3.0), (12, 30, 0.6)]  # fmt: skip
    out = []
    for aR, aL, z in spec:
        right = robot.beat(deg(aR) * scale, z if aR > 0 else 1.0)
        left = robot.beat(deg(aL) * scale, z if aL > 0 else 1.0)
        out.append(BeatPair(right, left))
    return out


def robot_at_bias(robot: RobotParams, gamma0: float) -> RobotParams:
    """``robot`` with bias ``gamma0`` (rad) and ``gamma_A,max`` shrunk to keep the fin in the servo range.

    At ``gamma0 = 30 deg`` the paper's 40 deg amplitude would sweep to -10 deg; the amplitude is
    then limited to ``min(gamma_A,max, gamma0 - servo_min, servo_max - gamma0)``.
    """
    amp = min(robot.amplitude_max, gamma0 - robot.servo_min, robot.servo_max - gamma0)
    if not amp > 0:
        raise ValueError(f"robot_at_bias: gamma0 = {math.degrees(gamma0):g} deg leaves no amplitude")
    return robot.with_values(gamma0=gamma0, amplitude_max=amp)


