"""Reference trajectories (section IV-B) and the reference samples the controllers read.

A reference robot moves with piecewise-constant body velocities ``(u_r, v_r, omega_r)``:

    dX_r/dt = u_r cos psi_r - v_r sin psi_r,  dY_r/dt = u_r sin psi_r + v_r cos psi_r,
    dpsi_r/dt = omega_r

(the paper's reference has ``v_r = 0``). Each constant-velocity segment is a straight line or a
circular arc, integrated in closed form: with ``tau = t - t_start`` and ``h = omega_r tau / 2``,

    psi_r = psi_0 + 2 h,   (X_r, Y_r) = (X_0, Y_0) + tau sinc(h) R(psi_0 + h) (u_r, v_r)

with ``sinc(h) = sin(h) / h`` (1 at h = 0), exact for arcs and lines alike (no numerical
integration). ``V_r = sqrt(u_r^2 + v_r^2)`` and ``psibar_r = atan2(v_r, u_r)`` (four-quadrant; pi
while the reference swims backwards), see docs/design.md, errata. Between switches the velocities are
constant, so ``dV_r = dpsibar_r = domega_r = 0``; the switches are steps (their impulses are not
represented).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fishlab.settings import ExperimentConfig

__all__ = [
    "ReferenceSample",
    "Reference",
    "piecewise_reference",
    "paper_reference",
    "circle_reference",
    "figure_eight_reference",
    "lawnmower_reference",
]


@dataclass(frozen=True)
class ReferenceSample:
    """The reference robot at one instant (section III-A, eq. 18 and 29-31, 37).

    Attributes
    ----------
    t : float            s
    X_r, Y_r : float     m, inertial position
    psi_r : float        rad, heading (not wrapped)
    u_r, v_r : float     m/s, body-fixed velocities of the reference robot
    omega_r : float      rad/s, yaw rate
    V_r : float          m/s, ``sqrt(u_r^2 + v_r^2)`` (erratum: the paper prints dotted u_r, v_r)
    dV_r : float         m/s^2
    psibar_r : float     rad, four-quadrant angle of ``(u_r, v_r)`` (erratum: pi when u_r < 0)
    dpsibar_r : float    rad/s
    domega_r : float     rad/s^2
    """

    t: float
    X_r: float
    Y_r: float
    psi_r: float
    u_r: float
    v_r: float
    omega_r: float
    V_r: float
    dV_r: float
    psibar_r: float
    dpsibar_r: float
    domega_r: float

    @property
    def pose(self) -> np.ndarray:
        """``(X_r, Y_r, psi_r)``."""
        return np.array([self.X_r, self.Y_r, self.psi_r])

    def controller_tuple(self) -> tuple[float, float, float, float, float, float]:
        """``(V_r, dV_r, psibar_r, dpsibar_r, omega_r, domega_r)``, the ``reference`` argument of
        :meth:`fishlab.control.Backstepping.nominal_inputs`."""
        return (self.V_r, self.dV_r, self.psibar_r, self.dpsibar_r, self.omega_r, self.domega_r)


def _sinc(h):
    """``sin(h) / h`` with value 1 at 0 (numpy's sinc is normalised by pi)."""
    return np.sinc(np.asarray(h, dtype=float) / np.pi)


class Reference:
    """A piecewise-constant-velocity reference robot, integrated exactly (see module docstring).

    Build one with :func:`piecewise_reference` (or the ready-made constructors).

    Attributes
    ----------
    t_start, u_r, v_r, omega_r : ndarray, shape (n,)
        Segment start times (s, strictly increasing) and body velocities (m/s, m/s, rad/s).
    X0, Y0, psi0 : ndarray, shape (n,)
        The reference pose at each segment's start (m, m, rad), from the closed form.
    duration : float
        Nominal length in s (trials run over ``[t_start[0], t_start[0] + duration]``); the last
        segment continues beyond it.
    name : str
    """

    def __init__(self, segments, psi0: float, start, duration: float, name: str = "piecewise"):
        rows = [tuple(seg) for seg in segments]
        if not rows:
            raise ValueError("piecewise_reference: segments must not be empty")
        table = np.zeros((len(rows), 4))
        for k, row in enumerate(rows):
            if len(row) not in (3, 4):
                raise ValueError(
                    f"segment {k} = {row!r}: expected (t_start, u_r, omega_r) or (t_start, u_r, omega_r, v_r)"
                )
            try:
                vals = [float(v) for v in row]
            except (TypeError, ValueError):
                raise ValueError(f"segment {k} = {row!r}: entries must be numbers") from None
            if not all(math.isfinite(v) for v in vals):
                raise ValueError(f"segment {k} = {row!r}: entries must be finite")
            table[k, : len(vals)] = vals
        if np.any(np.diff(table[:, 0]) <= 0):
            raise ValueError(f"segment start times must be strictly increasing, got {table[:, 0].tolist()}")
        start = tuple(start)
        if len(start) != 2 or not all(math.isfinite(float(v)) for v in start):
            raise ValueError(f"start must be (X0, Y0) in m, got {start!r}")
        if not math.isfinite(float(psi0)):
            raise ValueError(f"psi0 must be finite, got {psi0!r}")
        duration = float(duration)
        if not (math.isfinite(duration) and duration > 0):
            raise ValueError(f"duration must be > 0 s, got {duration!r}")
        self.t_start = table[:, 0].copy()
        self.u_r = table[:, 1] + 0.0
        self.omega_r = table[:, 2] + 0.0
        self.v_r = table[:, 3] + 0.0  # + 0.0 turns -0.0 into 0.0 so atan2 gives +pi, not -pi
        self.duration = duration
        self.name = str(name)
        n = len(rows)
        self.X0, self.Y0, self.psi0 = np.zeros(n), np.zeros(n), np.zeros(n)
        self.X0[0], self.Y0[0], self.psi0[0] = float(start[0]), float(start[1]), float(psi0)
        for k in range(1, n):
            pose = self._advance(k - 1, self.t_start[k] - self.t_start[k - 1])
            self.X0[k], self.Y0[k], self.psi0[k] = pose
        for arr in (self.t_start, self.u_r, self.omega_r, self.v_r, self.X0, self.Y0, self.psi0):
            arr.setflags(write=False)

    def __repr__(self) -> str:
        return f"Reference(name={self.name!r}, segments={len(self.t_start)}, duration={self.duration:g} s)"

    @property
    def t0(self) -> float:
        """Start time in s."""
        return float(self.t_start[0])

    @property
    def t_end(self) -> float:
        """``t0 + duration`` in s."""
        return self.t0 + self.duration

    @property
    def switch_times(self) -> np.ndarray:
        """Times (s) at which the velocities step (segment starts after the first)."""
        return self.t_start[1:].copy()

    def _advance(self, k, tau):
        h = 0.5 * self.omega_r[k] * tau
        mid = self.psi0[k] + h
        s = tau * _sinc(h)
        c, sn = np.cos(mid), np.sin(mid)
        u, v = self.u_r[k], self.v_r[k]
        return (
            self.X0[k] + s * (u * c - v * sn),
            self.Y0[k] + s * (u * sn + v * c),
            self.psi0[k] + 2.0 * h,
        )

    def _segment(self, times) -> np.ndarray:
        times = np.asarray(times, dtype=float)
        if not np.all(np.isfinite(times)):
            raise ValueError("reference times must be finite")
        if np.any(times < self.t0):
            raise ValueError(f"reference {self.name!r} starts at t = {self.t0:g} s, not {times.min():g} s")
        return np.searchsorted(self.t_start, times, side="right") - 1

    def pose(self, times) -> np.ndarray:
        """Reference poses ``(X_r, Y_r, psi_r)`` at ``times`` (s), shape ``times.shape + (3,)``.

        Exact closed form (module docstring); ``psi_r`` is not wrapped.
        """
        times = np.asarray(times, dtype=float)
        k = self._segment(times)
        X, Y, psi = self._advance(k, times - self.t_start[k])
        return np.stack([X, Y, psi], axis=-1)

    def velocity(self, times) -> np.ndarray:
        """Body velocities ``(u_r, v_r, omega_r)`` in force at ``times`` (s), shape ``(..., 3)``."""
        k = self._segment(times)
        return np.stack([self.u_r[k], self.v_r[k], self.omega_r[k]], axis=-1)

    def sample(self, t: float) -> ReferenceSample:
        """The :class:`ReferenceSample` at time ``t`` (s); at a switch the new segment applies."""
        t = float(t)
        k = int(self._segment(t))
        X, Y, psi = self._advance(k, t - self.t_start[k])
        u, v, w = float(self.u_r[k]), float(self.v_r[k]), float(self.omega_r[k])
        return ReferenceSample(
            t=t, X_r=float(X), Y_r=float(Y), psi_r=float(psi), u_r=u, v_r=v, omega_r=w,
            V_r=math.hypot(u, v), dV_r=0.0, psibar_r=math.atan2(v, u), dpsibar_r=0.0, domega_r=0.0,
        )  # fmt: skip

    def extent(self, step: float = 0.05) -> tuple[float, float, float, float]:
        """``(X_min, X_max, Y_min, Y_max)`` in m over ``[t0, t_end]``, sampled every ``step`` s
        plus every switch (the path moves at most ``V_r step`` between samples)."""
        times = np.union1d(np.arange(self.t0, self.t_end, step), np.append(self.t_start, self.t_end))
        times = times[times <= self.t_end]
        p = self.pose(times)
        return (float(p[:, 0].min()), float(p[:, 0].max()), float(p[:, 1].min()), float(p[:, 1].max()))

    def fits_tank(self, config: ExperimentConfig | None = None) -> bool:
        """True when the path over ``[t0, t_end]`` keeps the tank margin from every wall."""
        cfg = ExperimentConfig.default() if config is None else config
        x0, x1, y0, y1 = self.extent()
        m = cfg.tank_margin
        return x0 >= m and y0 >= m and x1 <= cfg.tank_length - m and y1 <= cfg.tank_width - m


def piecewise_reference(segments, psi0: float, start=(0.0, 0.0), duration: float | None = None,
                        name: str = "piecewise") -> Reference:  # fmt: skip
    """A reference from piecewise-constant body velocities, integrated exactly.

    Parameters
    ----------
    segments : sequence of (t_start, u_r, omega_r) or (t_start, u_r, omega_r, v_r)
        Start times in s (strictly increasing; the first is the reference's start time), surge
        ``u_r`` and sway ``v_r`` in m/s (``v_r = 0`` if omitted), yaw rate ``omega_r`` in rad/s.
        Each segment lasts until the next one starts; the last one forever.
    psi0 : float
        Heading at the first start time, rad.
    start : (X0, Y0)
        Position at the first start time, m.
    duration : float, optional
        Nominal length in s. Default: up to the last switch, plus as long again as the
        last-but-one segment lasted; required when there is a single segment.
    name : str
        Label for plots and tables.

    Returns
    -------
    Reference
    """
    rows = [tuple(seg) for seg in segments]
    if not rows:
        raise ValueError("piecewise_reference: segments must not be empty")
    if duration is None:
        if len(rows) < 2:
            raise ValueError("piecewise_reference: pass duration= for a single-segment reference")
        try:
            starts = [float(r[0]) for r in rows]
        except (TypeError, ValueError, IndexError):
            raise ValueError("piecewise_reference: segment start times must be numbers") from None
        duration = 2 * starts[-1] - starts[-2] - starts[0]
    return Reference(rows, psi0, start, duration, name)


def paper_reference(config: ExperimentConfig | None = None) -> Reference:
    """The reference trajectory of section IV-B (velocity steps from ``data/experiment.toml``).

    Backward straight (t < 30 s), backward arcs (30-150 s), forward straight (150-180 s), forward
    right turn (t >= 180 s), ``psi_r(0) = pi``; start position and duration as chosen in the file.
    """
    cfg = ExperimentConfig.default() if config is None else config
    return Reference(
        cfg.paper_segments, cfg.paper_psi0, (cfg.paper_start_x, cfg.paper_start_y), cfg.duration, "paper"
    )


def circle_reference(radius: float | None = None, speed: float | None = None, laps: float | None = None,
                     config: ExperimentConfig | None = None) -> Reference:  # fmt: skip
    """A counter-clockwise circle centred in the tank, starting at its bottom heading +X.

    ``radius`` (m), ``speed`` (m/s, forward) and ``laps`` default to ``[circle]`` of
    ``data/experiment.toml``; ``omega_r = speed / radius``; duration ``laps 2 pi radius / speed``.
    """
    cfg = ExperimentConfig.default() if config is None else config
    R = cfg.circle_radius if radius is None else float(radius)
    u = cfg.circle_speed if speed is None else float(speed)
    n = cfg.circle_laps if laps is None else float(laps)
    if not (R > 0 and u > 0 and n > 0):
        raise ValueError(f"circle_reference: radius, speed, laps must be > 0 (got {R}, {u}, {n})")
    cx, cy = cfg.tank_centre
    return Reference([(0.0, u, u / R)], 0.0, (cx, cy - R), n * 2 * math.pi * R / u, "circle")


def figure_eight_reference(radius: float | None = None, speed: float | None = None,
                           config: ExperimentConfig | None = None) -> Reference:  # fmt: skip
    """A figure-eight of two tangent circles, crossing at the tank centre.

    Starts at the centre heading +Y, goes once round the right circle clockwise, then once round
    the left circle counter-clockwise. ``radius`` (m) and ``speed`` (m/s) default to
    ``[figure_eight]`` of ``data/experiment.toml``; duration ``4 pi radius / speed``.
    """
    cfg = ExperimentConfig.default() if config is None else config
    R = cfg.eight_radius if radius is None else float(radius)
    u = cfg.eight_speed if speed is None else float(speed)
    if not (R > 0 and u > 0):
        raise ValueError(f"figure_eight_reference: radius and speed must be > 0 (got {R}, {u})")
    lap = 2 * math.pi * R / u
    segments = [(0.0, u, -u / R), (lap, u, u / R)]
    return Reference(segments, math.pi / 2, cfg.tank_centre, 2 * lap, "figure-eight")


def lawnmower_reference(lane_length: float | None = None, lane_spacing: float | None = None,
                        lanes: int | None = None, speed: float | None = None,
                        config: ExperimentConfig | None = None) -> Reference:  # fmt: skip
    """A survey ("lawnmower") pattern: straight lanes along X joined by half-circle turns.

    The first lane runs in +X; turns alternate left and right with radius ``lane_spacing / 2``;
    the pattern is centred in the tank. Defaults from ``[lawnmower]`` of ``data/experiment.toml``
    (m, m, -, m/s). Duration: all lanes and turns.
    """
    cfg = ExperimentConfig.default() if config is None else config
    L = cfg.mower_lane_length if lane_length is None else float(lane_length)
    s = cfg.mower_lane_spacing if lane_spacing is None else float(lane_spacing)
    n = int(cfg.mower_lanes) if lanes is None else lanes
    u = cfg.mower_speed if speed is None else float(speed)
    if not isinstance(n, int | np.integer) or n < 1:
        raise ValueError(f"lawnmower_reference: lanes must be a positive integer, got {n!r}")
    if not (L > 0 and s > 0 and u > 0):
        raise ValueError(f"lawnmower_reference: lane_length, lane_spacing, speed must be > 0: {L}, {s}, {u}")
    r = 0.5 * s
    t_lane, t_turn = L / u, math.pi * r / u
    segments, t = [], 0.0
    for k in range(n):
        segments.append((t, u, 0.0))
        t += t_lane
        if k < n - 1:
            segments.append((t, u, (u if k % 2 == 0 else -u) / r))
            t += t_turn
    cx, cy = cfg.tank_centre
    return Reference(segments, 0.0, (cx - 0.5 * L, cy - 0.5 * (n - 1) * s), t, "lawnmower")
