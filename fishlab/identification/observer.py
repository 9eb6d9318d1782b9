"""High-gain observers that turn camera poses into body-fixed velocities and accelerations.

The paper (section IV) estimates the robot's velocities from the measured position and heading
with a high-gain observer (HGO) and, for the identification of section IV-A, the body-fixed
accelerations with an *extended* high-gain observer (EHGO). Neither is specified further; this
module makes one consistent choice.

Each inertial channel ``y in {X, Y, psi}`` is treated as a chain of integrators observed by

    HGO  (order 2):  xh1' = xh2 + (a1/eps)(y - xh1),      xh2' = (a2/eps^2)(y - xh1)
    EHGO (order 3):  xh1' = xh2 + (a1/eps)(y - xh1),      xh2' = xh3 + (a2/eps^2)(y - xh1),
                     xh3' = (a3/eps^3)(y - xh1)

with the coefficients of ``(s + 1)^n`` (``a = (2, 1)`` and ``(3, 3, 1)``): every observer pole
sits at ``-1/eps``. Small ``eps`` means fast convergence and little lag but amplified
measurement noise (roughly ``eps^-1/2`` for rates and ``eps^-3/2`` for accelerations); notebook 03
shows the trade-off. Between camera samples the measurement is interpolated linearly (a
first-order hold, causal because both end samples are known when the later one arrives) and the
observer is advanced exactly with a matrix exponential, so any sample interval is stable. A
missing frame (``pose=None``, no marker found) only predicts (chain of integrators, no
correction); when the next pose arrives the gap is treated as one longer sample interval.

Heading measurements arrive wrapped to ``(-pi, pi]``; each one is unwrapped against the
observer's own prediction, so the heading estimate is continuous through any number of turns
and across gaps. Body-fixed quantities follow from the inertial rates and the estimated heading:

    v_cx =  cos(psi) X' + sin(psi) Y',       v_cy = -sin(psi) X' + cos(psi) Y',   omega_z = psi'
    dv_cx/dt =  cos(psi) X'' + sin(psi) Y'' + omega_z v_cy
    dv_cy/dt = -sin(psi) X'' + cos(psi) Y'' - omega_z v_cx,       d omega_z/dt = psi''

(the kinematics of eq. (7) inverted; the accelerations are the time derivatives of the
body-fixed velocities, i.e. the left-hand side of eq. (7)). Gains and the camera model live in
``data/observer.toml`` (:func:`ObserverParams.default`, :func:`CameraModel.default`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import llvmlite.ir
import numba
import numba.extending
import numpy as np
from scipy.linalg import expm

from fishlab.angles import wrap_angle
from fishlab.config import Bound, check_bounds, schema_keys
from fishlab.params import ParameterError, data_path, load_toml_table

__all__ = [
    "CameraModel",
    "ObserverEstimate",
    "ObserverParams",
    "PoseObserver",
    "StateEstimates",
    "estimate_states",
    "noise_lag_tradeoff",
]

_OBSERVER_SCHEMA = {
    "observer": {
        "epsilon": "epsilon",
        "epsilon_extended": "epsilon_extended",
        "max_gap": "max_gap",
        "warmup": "warmup",
    },
    "camera": {
        "frame_rate": "frame_rate",
        "marker_noise_px": "marker_noise_px",
        "dropout_probability": "dropout_probability",
    },
}


# Plausibility bounds (file units); the frame rate paces the live loop and max_gap flags stale
# estimates, so both are safety-relevant.
_OBSERVER_BOUNDS = {
    "epsilon": Bound(0, 10, "s", lo_open=True), "epsilon_extended": Bound(0, 10, "s", lo_open=True),
    "max_gap": Bound(0, 10, "s", lo_open=True), "warmup": Bound(0, 1000),
    "frame_rate": Bound(1, 1000, "Hz"), "marker_noise_px": Bound(0, 100, "px"),
    "dropout_probability": Bound(0, 1, hi_open=True),
}  # fmt: skip


def _load(path=None) -> tuple[dict[str, float], str]:
    path = data_path("observer.toml") if path is None else path
    values = load_toml_table(path, _OBSERVER_SCHEMA)
    check_bounds(path, values, _OBSERVER_BOUNDS, schema_keys(_OBSERVER_SCHEMA))
    return values, str(path)


@dataclass(frozen=True)
class ObserverParams:
    """Observer settings (``[observer]`` of ``data/observer.toml``).

    Attributes
    ----------
    epsilon : float
        s, HGO gain parameter (all poles at ``-1/epsilon``).
    epsilon_extended : float
        s, the EHGO's gain parameter.
    max_gap : float
        s, an estimate is flagged invalid when the last measured pose is older than this.
    warmup : float
        -, estimates are flagged invalid until ``warmup * epsilon`` s after a reset.
    """

    epsilon: float
    epsilon_extended: float
    max_gap: float
    warmup: float
    source: str = "<ObserverParams>"

    def __post_init__(self):
        for name in ("epsilon", "epsilon_extended", "max_gap"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ParameterError(f"{self.source}: [observer] {name} = {value!r} must be > 0")
        if not (isinstance(self.warmup, int | float) and math.isfinite(self.warmup) and self.warmup >= 0):
            raise ParameterError(f"{self.source}: [observer] warmup = {self.warmup!r} must be >= 0")

    @classmethod
    def default(cls, path=None) -> ObserverParams:
        """Load ``data/observer.toml`` (or ``path``)."""
        values, source = _load(path)
        keys = ("epsilon", "epsilon_extended", "max_gap", "warmup")
        return cls(**{k: values[k] for k in keys}, source=source)


@dataclass(frozen=True)
class CameraModel:
    """Overhead-camera measurement model (``[camera]`` of ``data/observer.toml`` with the
    geometry of ``data/camera.toml``).

    The pose is the mean of two marker centroids (position) and the direction from the posterior
    to the anterior marker (heading), as in section IV. Each centroid has independent Gaussian
    noise of ``marker_noise_px`` pixels per axis; one pixel is ``tank_length / image_width_px``
    metres (1280 px over 2.3 m: 1.8 mm/px).

    Attributes
    ----------
    frame_rate : Hz.  image_width_px : px.  tank_length : m.  marker_noise_px : px.
    marker_separation : m.  dropout_probability : - (a frame without a usable marker pair).
    """

    frame_rate: float
    image_width_px: float
    tank_length: float
    marker_noise_px: float
    marker_separation: float
    dropout_probability: float
    source: str = "<CameraModel>"

    def __post_init__(self):
        for name in ("frame_rate", "image_width_px", "tank_length", "marker_separation"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ParameterError(f"{self.source}: [camera] {name} = {value!r} must be > 0")
        if not (math.isfinite(self.marker_noise_px) and self.marker_noise_px >= 0):
            raise ParameterError(
                f"{self.source}: [camera] marker_noise_px = {self.marker_noise_px!r} must be >= 0"
            )
        if not 0.0 <= self.dropout_probability < 1.0:
            raise ParameterError(
                f"{self.source}: [camera] dropout_probability = {self.dropout_probability!r} "
                "must be in [0, 1)"
            )

    @classmethod
    def default(cls, path=None, camera_path=None) -> CameraModel:
        """Load ``[camera]`` of ``data/observer.toml`` (or ``path``): frame rate, marker noise and
        dropout; the image width, the tank length and the marker separation come from the camera
        file (``data/camera.toml`` or ``camera_path``, :func:`fishlab.calibration.load_camera_file`),
        their one source."""
        from fishlab.calibration import load_camera_file

        values, source = _load(path)
        calibration, spec = load_camera_file(camera_path)
        keys = ("frame_rate", "marker_noise_px", "dropout_probability")
        return cls(
            **{k: values[k] for k in keys},
            image_width_px=float(calibration.image_size[0]),
            tank_length=float(calibration.tank_size[0]),
            marker_separation=float(spec.separation),
            source=f"{source} + {calibration.source}",
        )

    def with_values(self, **changes) -> CameraModel:
        """A copy with some fields changed (validated again)."""
        from dataclasses import replace

        return replace(self, **changes)

    @property
    def metres_per_px(self) -> float:
        """Size of one pixel on the tank in m."""
        return self.tank_length / self.image_width_px

    @property
    def marker_noise(self) -> float:
        """One marker centroid's noise standard deviation per axis in m."""
        return self.marker_noise_px * self.metres_per_px

    @property
    def position_noise(self) -> float:
        """Noise standard deviation of the pose's X and Y (mean of two markers) in m."""
        return self.marker_noise / math.sqrt(2.0)

    @property
    def heading_noise(self) -> float:
        """Noise standard deviation of the heading in rad (small-noise limit)."""
        return math.sqrt(2.0) * self.marker_noise / self.marker_separation

    def measure(self, times, states, rng: np.random.Generator) -> np.ndarray:
        """Simulated camera poses of true ``states`` (n, 6) at ``times`` (n,) s.

        Each marker (anterior at ``+d/2`` along the body axis, posterior at ``-d/2``) gets
        Gaussian pixel noise; the pose is their mean and the heading their direction, wrapped
        to ``[-pi, pi)``. Frames dropped with ``dropout_probability`` are NaN rows.

        Returns
        -------
        ndarray, shape (n, 3)
            ``(X, Y, psi)`` in m, m, rad.
        """
        if not isinstance(rng, np.random.Generator):
            raise TypeError("measure: rng must be a numpy.random.Generator")
        states = np.asarray(states, dtype=float)
        times = np.asarray(times, dtype=float)
        if states.ndim != 2 or states.shape[1] < 3 or states.shape[0] != times.shape[0]:
            raise ValueError("measure: states must have shape (n, >=3) matching times (n,)")
        half = 0.5 * self.marker_separation
        axis = np.stack([np.cos(states[:, 2]), np.sin(states[:, 2])], axis=1)
        head = states[:, :2] + half * axis + rng.normal(0.0, self.marker_noise, (len(times), 2))
        tail = states[:, :2] - half * axis + rng.normal(0.0, self.marker_noise, (len(times), 2))
        centre = 0.5 * (head + tail)
        d = head - tail
        psi = wrap_angle(np.arctan2(d[:, 1], d[:, 0]))
        poses = np.column_stack([centre, psi])
        drop = rng.random(len(times)) < self.dropout_probability
        poses[drop] = np.nan
        return poses


# --- the observer's linear core ------------------------------------------------------------
def _coefficients(order: int) -> np.ndarray:
    return np.array([math.comb(order, k) for k in range(1, order + 1)], dtype=float)


@lru_cache(maxsize=256)
def _transition(order: int, epsilon: float, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact one-interval map of the observer with a first-order-hold measurement.

    ``x(dt) = Ad x(0) + G0 y0 + G1 (y1 - y0) / dt``.
    """
    a = _coefficients(order)
    gains = a / epsilon ** np.arange(1, order + 1)
    A = np.diag(np.ones(order - 1), 1)
    A[:, 0] -= gains
    M = np.zeros((order + 2, order + 2))
    M[:order, :order] = A
    M[:order, order] = gains
    M[order, order + 1] = 1.0
    E = expm(M * dt)
    return E[:order, :order].copy(), E[:order, order].copy(), E[:order, order + 1].copy()


def _predict_matrix(order: int, dt: float) -> np.ndarray:
    """Open-loop chain of integrators over ``dt`` (constant velocity or acceleration)."""
    P = np.eye(order)
    for i in range(order):
        for j in range(i + 1, order):
            P[i, j] = dt ** (j - i) / math.factorial(j - i)
    return P


@dataclass(frozen=True)
class ObserverEstimate:
    """One observer output.

    Attributes
    ----------
    t : float
        s.
    pose : ndarray (3,)
        ``(X, Y, psi)`` in m, m, rad; heading unwrapped (continuous).
    velocity_body : ndarray (3,)
        ``(v_cx, v_cy, omega_z)`` in m/s, m/s, rad/s.
    acceleration_body : ndarray (3,) or None
        ``(dv_cx/dt, dv_cy/dt, d omega_z/dt)`` in m/s^2, m/s^2, rad/s^2 (extended observer only).
    valid : bool
        False during the warm-up after a reset, when the last pose is older than ``max_gap``,
        and before the first pose.
    measured : bool
        True when this step used a measured pose (False: prediction only).
    """

    t: float
    pose: np.ndarray
    velocity_body: np.ndarray
    acceleration_body: np.ndarray | None
    valid: bool
    measured: bool

    def state(self) -> np.ndarray:
        """``(X, Y, psi, v_cx, v_cy, omega_z)``, shape (6,)."""
        return np.concatenate([self.pose, self.velocity_body])


def _body_frame(inertial: np.ndarray, extended: bool):
    """Body-fixed velocity (and acceleration) from channel states ``inertial`` (3, order)."""
    psi = inertial[2, 0]
    c, s = math.cos(psi), math.sin(psi)
    xd, yd, wz = inertial[0, 1], inertial[1, 1], inertial[2, 1]
    vx = c * xd + s * yd
    vy = -s * xd + c * yd
    vel = np.array([vx, vy, wz])
    if not extended:
        return vel, None
    xdd, ydd, wd = inertial[0, 2], inertial[1, 2], inertial[2, 2]
    acc = np.array([c * xdd + s * ydd + wz * vy, -s * xdd + c * ydd - wz * vx, wd])
    return vel, acc


_TWO_PI = 2.0 * math.pi
_FACTORIAL = np.array([1.0, 1.0, 2.0, 6.0])  # k! for the chain of integrators (order <= 3)


@numba.extending.intrinsic
def _fma(typingctx, a, b, c):
    """``a * b + c`` rounded once (LLVM's ``llvm.fma``; a hardware FMA where the CPU has one)."""
    sig = numba.types.float64(numba.types.float64, numba.types.float64, numba.types.float64)

    def codegen(context, builder, signature, args):
        double = llvmlite.ir.DoubleType()
        fnty = llvmlite.ir.FunctionType(double, [double, double, double])
        fn = builder.module.declare_intrinsic("llvm.fma", [double], fnty)
        return builder.call(fn, args)

    return sig, codegen


@numba.njit(cache=True, nogil=True)
def _row_times(a, b, out):
    """``out = a @ b.T`` for ``a`` (3, n), ``b`` (n, n), summed as NumPy's matmul (OpenBLAS
    dgemm) sums these small products: the first product rounded, then one FMA per further
    term. Same bits as ``a @ b.T``, so the compiled observer gives update()'s numbers exactly."""
    n = a.shape[1]
    for c in range(a.shape[0]):
        for k in range(n):
            acc = a[c, 0] * b[k, 0]
            for m in range(1, n):
                acc = _fma(a[c, m], b[k, m], acc)
            out[c, k] = acc


@numba.njit(cache=True, nogil=True)
def _advance_kernel(times, poses, missing, tidx, Ad, G0, G1, started, base, t_base, y_base, t0,
                    last_t, last_inertial, last_measured, last_valid, max_gap, warm):  # fmt: skip
    """:meth:`PoseObserver.update` over many frames in one call (the same steps, compiled).

    ``tidx[i]``: row of ``Ad, G0, G1`` (the exact transition of the interval ending at frame
    ``i``, computed by the caller) for measured frames that correct the observer, else -1.
    Returns the per-frame outputs and the observer's state after the last frame processed;
    ``status`` is the index of a frame whose time went backwards (processing stopped), or -1.
    """
    n = times.shape[0]
    order = base.shape[1]
    inertial = np.zeros((n, 3, order))
    t_out = times.copy()
    measured = np.zeros(n, dtype=np.bool_)
    valid = np.zeros(n, dtype=np.bool_)
    base = base.copy()
    y_base = y_base.copy()
    last_inertial = last_inertial.copy()
    pred = np.zeros((3, order))
    P = np.zeros((order, order))
    status = -1
    for i in range(n):
        t = times[i]
        if not started:
            if missing[i]:
                continue  # before the first pose: zero estimate, not valid, not measured
            base[:, :] = 0.0
            for c in range(3):
                base[c, 0] = poses[i, c]
                y_base[c] = poses[i, c]
            t_base = t
            t0 = t
            started = True
            last_inertial[:, :] = base
            last_t = t
            last_measured = True
            last_valid = (t - t_base <= max_gap + 1e-12) and (t - t0 >= warm - 1e-12)
        else:
            dt = t - t_base
            if dt < -1e-12 or t < last_t - 1e-12:
                status = i
                break
            if dt > 1e-12:  # else a repeated time stamp: the last estimate again
                # chain of integrators over dt: base @ P(dt).T, P as _predict_matrix builds it
                for k in range(order):
                    for m in range(order):
                        P[k, m] = 1.0 if m == k else (dt ** (m - k) / _FACTORIAL[m - k] if m > k else 0.0)
                _row_times(base, P, pred)
                if missing[i]:
                    last_inertial[:, :] = pred
                    last_measured = False
                else:
                    y0 = poses[i, 0]
                    y1 = poses[i, 1]
                    d = poses[i, 2] - pred[2, 0]
                    y2 = pred[2, 0] + ((d + math.pi) % _TWO_PI - math.pi)
                    j = tidx[i]
                    s0 = (y0 - y_base[0]) / dt
                    s1 = (y1 - y_base[1]) / dt
                    s2 = (y2 - y_base[2]) / dt
                    _row_times(base, Ad[j], pred)  # base @ Ad.T + outer(y_base, G0) + outer(slope, G1)
                    for c in range(3):
                        yb = y_base[c]
                        sl = s0 if c == 0 else (s1 if c == 1 else s2)
                        for k in range(order):
                            pred[c, k] = (pred[c, k] + yb * G0[j, k]) + sl * G1[j, k]
                    base[:, :] = pred
                    y_base[0] = y0
                    y_base[1] = y1
                    y_base[2] = y2
                    t_base = t
                    last_inertial[:, :] = base
                    last_measured = True
                last_t = t
                last_valid = (t - t_base <= max_gap + 1e-12) and (t - t0 >= warm - 1e-12)
        inertial[i] = last_inertial
        t_out[i] = last_t
        measured[i] = last_measured
        valid[i] = last_valid
    return (status, inertial, t_out, measured, valid, started, base, t_base, y_base, t0, last_t,
            last_inertial, last_measured, last_valid)  # fmt: skip


@numba.njit(cache=True, nogil=True)
def _body_frame_many(inertial, extended):
    """:func:`_body_frame` of every row of ``inertial`` (n, 3, order)."""
    n = inertial.shape[0]
    vel = np.zeros((n, 3))
    acc = np.zeros((n, 3))
    for i in range(n):
        psi = inertial[i, 2, 0]
        c, s = math.cos(psi), math.sin(psi)
        xd, yd, wz = inertial[i, 0, 1], inertial[i, 1, 1], inertial[i, 2, 1]
        vx = c * xd + s * yd
        vy = -s * xd + c * yd
        vel[i, 0], vel[i, 1], vel[i, 2] = vx, vy, wz
        if extended:
            xdd, ydd, wd = inertial[i, 0, 2], inertial[i, 1, 2], inertial[i, 2, 2]
            acc[i, 0] = c * xdd + s * ydd + wz * vy
            acc[i, 1] = -s * xdd + c * ydd - wz * vx
            acc[i, 2] = wd
    return vel, acc


class PoseObserver:
    """High-gain observer (``extended=False``) or extended HGO (``extended=True``) of the pose.

    Parameters
    ----------
    epsilon : float, optional
        Gain parameter in s (poles at ``-1/epsilon``). Default: ``epsilon`` (HGO) or
        ``epsilon_extended`` (EHGO) from ``data/observer.toml``.
    extended : bool
        Also estimate accelerations (third-order chain per channel).
    params : ObserverParams, optional
        Validity settings (``max_gap``, ``warmup``) and default gains.

    Use ``reset(t0, pose0)`` then ``update(t, pose)`` for every camera frame, ``pose=None``
    for a frame without markers. Outputs are always finite.
    """

    def __init__(
        self, epsilon: float | None = None, extended: bool = False, params: ObserverParams | None = None
    ):
        self.params = ObserverParams.default() if params is None else params
        if epsilon is None:
            epsilon = self.params.epsilon_extended if extended else self.params.epsilon
        if not (isinstance(epsilon, int | float) and math.isfinite(epsilon) and epsilon > 0):
            raise ValueError(f"PoseObserver: epsilon = {epsilon!r} s must be a finite number > 0")
        self.epsilon = float(epsilon)
        self.extended = bool(extended)
        self.order = 3 if extended else 2
        self._base = None  # channel states (3, order) at the last measured pose
        self._t_base = math.nan
        self._y_base = np.zeros(3)
        self._t0 = math.nan
        self._last = None
        # update_many's exact transitions at self._rows_epsilon: {dt: row} of the stacked (Ad, G0, G1)
        self._rows_epsilon = self.epsilon
        self._rows: dict[float, int] = {}
        self._raw_rows: dict[float, int] = {}
        self._last_inertial = None  # channel states of the last estimate (= inertial_state())
        self._tables = (np.zeros((1, self.order, self.order)), np.zeros((1, self.order)),
                        np.zeros((1, self.order)))  # fmt: skip

    # --- life cycle -------------------------------------------------------------------------
    def reset(self, t0: float, pose0) -> ObserverEstimate:
        """Start at time ``t0`` (s) at measured ``pose0 = (X, Y, psi)`` with zero rates."""
        t0 = float(t0)
        pose0 = self._checked_pose(pose0, "reset")
        if pose0 is None or not math.isfinite(t0):
            raise ValueError("PoseObserver.reset: t0 and pose0 must be finite")
        self._base = np.zeros((3, self.order))
        self._base[:, 0] = pose0
        self._y_base = pose0.copy()
        self._t_base = t0
        self._t0 = t0
        self._last = self._estimate(t0, self._base, measured=True)
        return self._last

    @staticmethod
    def _checked_pose(pose, where):
        if pose is None:
            return None
        arr = np.asarray(pose, dtype=float).reshape(-1)
        if arr.shape != (3,):
            raise ValueError(f"PoseObserver.{where}: pose must be (X, Y, psi), got shape {arr.shape}")
        if np.any(np.isnan(arr)):
            return None  # a NaN pose is a missing frame
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"PoseObserver.{where}: pose must be finite, got {arr!r}")
        return arr

    def update(self, t: float, pose=None) -> ObserverEstimate:
        """Advance to time ``t`` (s) with the measured pose (m, m, rad; heading may be wrapped),
        or ``None``/NaN when the frame has no marker (prediction only). Returns the estimate."""
        t = float(t)
        if not math.isfinite(t):
            raise ValueError("PoseObserver.update: t must be finite")
        pose = self._checked_pose(pose, "update")
        if self._base is None:
            if pose is None:
                zero = np.zeros(3)
                return ObserverEstimate(t, zero, zero.copy(), zero.copy() if self.extended else None,
                                        False, False)  # fmt: skip
            return self.reset(t, pose)
        dt = t - self._t_base
        if dt < -1e-12 or (self._last is not None and t < self._last.t - 1e-12):
            raise ValueError(f"PoseObserver.update: time went backwards ({t} s after {self._last.t} s)")
        if dt <= 1e-12:
            if pose is not None:  # a repeated time stamp: keep the first pose
                return self._last
            return self._last
        predicted = self._base @ _predict_matrix(self.order, dt).T
        if pose is None:
            self._last = self._estimate(t, predicted, measured=False)
            return self._last
        y = pose.copy()
        y[2] = predicted[2, 0] + float(wrap_angle(y[2] - predicted[2, 0]))
        Ad, G0, G1 = _transition(self.order, self.epsilon, round(dt, 12))
        slope = (y - self._y_base) / dt
        self._base = self._base @ Ad.T + np.outer(self._y_base, G0) + np.outer(slope, G1)
        self._y_base = y
        self._t_base = t
        self._last = self._estimate(t, self._base, measured=True)
        return self._last

    def update_many(self, times, poses) -> StateEstimates:
        """:meth:`update` for every frame of ``times`` (n,) s and ``poses`` (n, 3), in one call.

        The same observer steps as ``n`` calls of :meth:`update` (a compiled loop; the exact
        transitions are the same cached matrix exponentials, the small matrix products summed as
        NumPy's matmul sums them with OpenBLAS: bit for bit the same numbers where that holds,
        else equal to rounding, ~1e-15 relative); afterwards the observer is where those calls
        would have left it. A NaN row
        is a frame without markers. Rows before the first pose ever received are zero and not
        valid (as :meth:`update` returns them); a repeated time stamp repeats the last estimate
        (its ``t`` is the earlier time, as from :meth:`update`).

        Returns
        -------
        StateEstimates
            Per frame: the estimate :meth:`update` would have returned.

        Raises
        ------
        ValueError
            On shapes other than (n,) and (n, 3), a non-finite time or an infinite pose, or a
            time that goes backwards (the frames before it are processed).
        """
        times = np.ascontiguousarray(times, dtype=float)
        poses = np.ascontiguousarray(poses, dtype=float)
        if times.ndim != 1 or poses.shape != (times.shape[0], 3):
            raise ValueError(f"PoseObserver.update_many: need times (n,) and poses (n, 3), "
                             f"got {times.shape} and {poses.shape}")  # fmt: skip
        if not np.all(np.isfinite(times)):
            raise ValueError("PoseObserver.update_many: times must be finite")
        if np.any(np.isinf(poses)):
            raise ValueError("PoseObserver.update_many: poses must be finite or NaN (missing)")
        missing = np.any(np.isnan(poses), axis=1)
        order = self.order
        started = self._base is not None
        if self._rows_epsilon != self.epsilon:  # the gain was changed: the cached transitions are stale
            self._rows_epsilon, self._rows, self._raw_rows = self.epsilon, {}, {}
        # the exact transition of each correcting interval: the same lru-cached matrices as update()
        tidx = np.full(times.shape[0], -1, dtype=np.int64)
        meas = np.flatnonzero(~missing)
        if meas.size:
            t_meas = times[meas]
            if started:
                prev, corrected = np.concatenate(([self._t_base], t_meas[:-1])), meas
            else:  # the first pose resets the observer; the following ones correct it
                prev, corrected, t_meas = t_meas[:-1], meas[1:], t_meas[1:]
            dts = t_meas - prev
            if np.all(dts > 1e-12):
                raw = self._raw_rows  # float dt -> row of round(dt, 12), as update() rounds it
                rows = [raw.get(dt) for dt in dts.tolist()]
                if None in rows:
                    rows = [raw.setdefault(dt, self._transition_row(round(dt, 12))) for dt in dts.tolist()]
                tidx[corrected] = rows
            else:  # repeated time stamps (or time going backwards: the kernel reports it)
                t_base = float(prev[0])
                for i, t in zip(corrected.tolist(), t_meas.tolist(), strict=True):
                    if t - t_base > 1e-12:
                        tidx[i], t_base = self._transition_row(round(t - t_base, 12)), t
        Ad, G0, G1 = self._tables
        had_base = started
        base = self._base if had_base else np.zeros((3, order))
        last = self._last
        last_inertial = self._last_inertial if had_base else np.zeros((3, order))
        out = _advance_kernel(
            times, poses, missing, tidx, Ad, G0, G1, had_base, base,
            self._t_base if had_base else math.nan, self._y_base,
            self._t0 if had_base else math.nan, last.t if had_base else -math.inf, last_inertial,
            bool(last.measured) if had_base else False, bool(last.valid) if had_base else False,
            self.params.max_gap, self.params.warmup * self.epsilon,
        )  # fmt: skip
        (status, inertial, t_out, measured, valid, now_started, base, t_base, y_base, t0, last_t,
         last_inertial, last_measured, last_valid) = out  # fmt: skip
        if now_started:
            self._base, self._t_base, self._y_base, self._t0 = base, float(t_base), y_base, float(t0)
            vel, acc = _body_frame(last_inertial, self.extended)
            self._last = ObserverEstimate(float(last_t), last_inertial[:, 0].copy(), vel, acc,
                                          bool(last_valid), bool(last_measured))  # fmt: skip
            self._last_inertial = last_inertial
        if status >= 0:
            raise ValueError(f"PoseObserver.update_many: time went backwards ({times[status]} s "
                             f"after {last_t} s)")  # fmt: skip
        vel, acc = _body_frame_many(inertial, self.extended)
        return StateEstimates(t_out, inertial[:, :, 0].copy(), vel, acc if self.extended else None,
                              valid, measured)  # fmt: skip

    def _transition_row(self, dt: float) -> int:
        """Row of :attr:`_tables` holding ``_transition(order, epsilon, dt)`` (added if new)."""
        row = self._rows.get(dt)
        if row is None:
            Ad, G0, G1 = _transition(self.order, self.epsilon, dt)
            new = (Ad, G0, G1)
            if self._rows:
                self._tables = tuple(np.concatenate([a, b[None]]) for a, b in zip(self._tables, new,
                                                                                   strict=True))  # fmt: skip
            else:
                self._tables = tuple(b[None].copy() for b in new)
            row = self._rows[dt] = len(self._rows)
        return row

    def _estimate(self, t, inertial, measured) -> ObserverEstimate:
        self._last_inertial = inertial
        vel, acc = _body_frame(inertial, self.extended)
        valid = (t - self._t_base <= self.params.max_gap + 1e-12) and (
            t - self._t0 >= self.params.warmup * self.epsilon - 1e-12
        )
        return ObserverEstimate(t, inertial[:, 0].copy(), vel, acc, bool(valid), bool(measured))

    def state(self) -> np.ndarray:
        """Latest ``(X, Y, psi, v_cx, v_cy, omega_z)``, shape (6,) (what controllers consume)."""
        if self._last is None:
            raise ValueError("PoseObserver.state: no pose received yet (call reset or update first)")
        return self._last.state()

    def inertial_state(self) -> np.ndarray:
        """Latest channel states (3, order): rows X, Y, psi; columns value, rate (, 2nd rate)."""
        if self._base is None or self._last is None:
            raise ValueError("PoseObserver.inertial_state: no pose received yet")
        dt = self._last.t - self._t_base
        return self._base @ _predict_matrix(self.order, dt).T


@dataclass(frozen=True)
class StateEstimates:
    """Batch observer output: arrays over the samples (see :func:`estimate_states`).

    Attributes
    ----------
    t : (n,) s.  pose : (n, 3) m, m, rad (unwrapped).  velocity_body : (n, 3) m/s, m/s, rad/s.
    acceleration_body : (n, 3) m/s^2, m/s^2, rad/s^2, or None (non-extended).
    valid : (n,) bool.  measured : (n,) bool.
    """

    t: np.ndarray
    pose: np.ndarray
    velocity_body: np.ndarray
    acceleration_body: np.ndarray | None
    valid: np.ndarray
    measured: np.ndarray

    @property
    def state(self) -> np.ndarray:
        """``(X, Y, psi, v_cx, v_cy, omega_z)`` per sample, shape (n, 6)."""
        return np.column_stack([self.pose, self.velocity_body])


def _run(times, poses, epsilon, extended, params):
    obs = PoseObserver(epsilon=epsilon, extended=extended, params=params)
    n = len(times)
    inertial = np.zeros((n, 3, obs.order))
    valid = np.zeros(n, dtype=bool)
    measured = np.zeros(n, dtype=bool)
    for k in range(n):
        pose = poses[k]
        est = obs.update(times[k], None if np.any(np.isnan(pose)) else pose)
        valid[k] = est.valid
        measured[k] = est.measured
        if obs._base is not None:
            inertial[k] = obs.inertial_state()
    return inertial, valid, measured


def estimate_states(
    times,
    poses,
    epsilon: float | None = None,
    extended: bool = True,
    two_sided: bool = False,
    params: ObserverParams | None = None,
) -> StateEstimates:
    """Run the observer over a recorded pose sequence (batch form, for identification).

    Parameters
    ----------
    times : array_like (n,)
        Strictly increasing sample times in s.
    poses : array_like (n, 3)
        Measured ``(X, Y, psi)`` in m, m, rad (heading may be wrapped); NaN rows are frames
        without markers. The first row must be a measured pose.
    epsilon : float, optional
        Observer gain parameter in s (default from ``data/observer.toml``).
    extended : bool
        Use the extended HGO and also return accelerations.
    two_sided : bool
        Offline only: run the observer forward and backward in time and average the two inertial
        estimates, which cancels the observer's lag to first order (a zero-phase smoother). Not
        causal, so never for control.

    Returns
    -------
    StateEstimates
    """
    times = np.asarray(times, dtype=float)
    poses = np.asarray(poses, dtype=float)
    if times.ndim != 1 or poses.shape != (len(times), 3):
        raise ValueError(
            f"estimate_states: need times (n,) and poses (n, 3), got {times.shape}, {poses.shape}"
        )
    if len(times) < 2 or not np.all(np.isfinite(times)) or np.any(np.diff(times) <= 0):
        raise ValueError("estimate_states: times must be finite, strictly increasing, at least 2 samples")
    if np.any(np.isnan(poses[0])):
        raise ValueError("estimate_states: the first pose must be measured (not NaN)")
    if np.any(np.isinf(poses)):
        raise ValueError("estimate_states: poses must be finite or NaN (missing)")
    params = ObserverParams.default() if params is None else params
    inertial, valid, measured = _run(times, poses, epsilon, extended, params)
    if two_sided:
        last = np.flatnonzero(~np.any(np.isnan(poses), axis=1))[-1]
        rev = np.arange(last, -1, -1)
        back, valid_b, _ = _run(-times[rev], poses[rev], epsilon, extended, params)
        back_full = inertial.copy()
        back_full[rev] = back
        back_full[:, :, 1] *= -1.0  # d/d(-t) = -d/dt; the second derivative keeps its sign
        # headings: the two passes unwrap independently; align the backward one to the forward one
        shift = 2.0 * math.pi * np.round((inertial[:, 2, 0] - back_full[:, 2, 0]) / (2.0 * math.pi))
        back_full[:, 2, 0] += shift
        valid_b_full = np.zeros(len(times), dtype=bool)
        valid_b_full[rev] = valid_b
        # weights: average where both passes are valid, else take the valid one (warm-up ends)
        w_f = np.where(valid | ~valid_b_full, 1.0, 0.0)
        w_b = np.where(valid_b_full | ~valid, 1.0, 0.0)
        w_b[last + 1 :] = 0.0
        w_f = w_f / (w_f + w_b)
        inertial = w_f[:, None, None] * inertial + (1.0 - w_f)[:, None, None] * back_full
        valid = valid | valid_b_full
    n = len(times)
    vel = np.zeros((n, 3))
    acc = np.zeros((n, 3)) if extended else None
    for k in range(n):
        v, a = _body_frame(inertial[k], extended)
        vel[k] = v
        if extended:
            acc[k] = a
    return StateEstimates(times.copy(), inertial[:, :, 0].copy(), vel, acc, valid, measured)


def noise_lag_tradeoff(
    times,
    states,
    camera: CameraModel,
    epsilons,
    rng: np.random.Generator,
    extended: bool = False,
    skip: float = 1.0,
) -> dict[str, np.ndarray]:
    """Split the observer's velocity error into noise and lag for a range of gains.

    The true ``states`` (n, 6) at ``times`` are measured once with camera noise and once
    without (no dropped frames in either); for each ``epsilon`` the causal observer runs on
    both. ``noise`` is the RMS difference of the two estimates (what the pixel noise costs),
    ``lag`` the RMS error of the noise-free estimate against the truth (what the filtering
    costs). Samples within ``skip`` s of the start are left out.

    Returns
    -------
    dict
        ``epsilon`` (m,), ``noise`` and ``lag`` (m, 3) for ``(v_cx, v_cy, omega_z)`` in
        m/s, m/s, rad/s.
    """
    times = np.asarray(times, dtype=float)
    states = np.asarray(states, dtype=float)
    cam = camera.with_values(dropout_probability=0.0)
    clean = cam.with_values(marker_noise_px=0.0).measure(times, states, rng)
    noisy = cam.measure(times, states, rng)
    noisy[0] = clean[0]
    use = times >= times[0] + skip
    eps_list = [float(e) for e in np.atleast_1d(epsilons)]
    noise = np.zeros((len(eps_list), 3))
    lag = np.zeros((len(eps_list), 3))
    for i, eps in enumerate(eps_list):
        a = estimate_states(times, clean, epsilon=eps, extended=extended)
        b = estimate_states(times, noisy, epsilon=eps, extended=extended)
        noise[i] = np.sqrt(np.mean((b.velocity_body[use] - a.velocity_body[use]) ** 2, axis=0))
        lag[i] = np.sqrt(np.mean((a.velocity_body[use] - states[use, 3:]) ** 2, axis=0))
    return {"epsilon": np.array(eps_list), "noise": noise, "lag": lag}
