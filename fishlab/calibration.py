"""The camera file (``data/camera.toml``): tank size, image-to-tank homography, marker spec.

Section IV-A of the paper: an overhead camera films the robot in a 2.3 m x 1.2 m enclosed area.
This module holds what every layer needs to know of that set-up without running a tracker:

* :class:`Pose` — a planar pose ``(x, y, psi)`` in tank metres and rad;
* :class:`CameraCalibration` — the plane homography between image pixels and tank metres,
  from the four pixels of the tank corners (a perspective view in general); optionally found
  from the yellow boundary lines;
* :class:`MarkerSpec` — marker geometry, HSV thresholds and gating;
* :func:`load_camera_file` / :func:`save_camera_file` — the one reader and writer of the file.

Frames: tank X along the 2.3 m side, Y along the 1.2 m side, heading ``psi`` counter-clockwise
from +X (the plant's ``(X, Y, psi)``). Pixels: ``u`` right, ``v`` down, pixel centres at
integer coordinates (OpenCV). The marker tracker itself is :mod:`fishlab.hardware.vision`.

May import: :mod:`fishlab.config` (core).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from pathlib import Path

import cv2
import numpy as np

from fishlab.config import Bound, ParameterError, check_bounds, data_path, load_toml_table, schema_keys

__all__ = ["CameraCalibration", "MarkerSpec", "Pose", "load_camera_file", "save_camera_file"]

_SCHEMA: dict[str, dict[str, str]] = {
    "image": {"width": "width", "height": "height"},
    "tank": {"length": "length", "width": "tank_width"},
    "corners": {f"p{k}_{c}": f"p{k}_{c}" for k in range(4) for c in ("u", "v")},
    "markers": {"diameter": "diameter", "separation": "separation"},
    "thresholds": {
        k: k
        for k in (
            "red_hue_max", "red_hue_min", "blue_hue_min", "blue_hue_max",
            "yellow_hue_min", "yellow_hue_max", "saturation_min", "value_min",
        )
    },
    "gating": {
        k: k for k in ("area_ratio_min", "area_ratio_max", "separation_tolerance", "roi_margin")
    },
}


# Plausibility bounds of a camera file (checked before anything is built from it), file units.
_HUE, _LEVEL, _PIXEL = Bound(0, 180, "OpenCV hue"), Bound(0, 255, "grey levels"), Bound(-1e5, 1e5, "px")
_BOUNDS = {
    "width": Bound(16, 16384, "px", integer=True), "height": Bound(16, 16384, "px", integer=True),
    "length": Bound(0, 100, "m", lo_open=True), "tank_width": Bound(0, 100, "m", lo_open=True),
    **{f"p{k}_{c}": _PIXEL for k in range(4) for c in ("u", "v")},
    "diameter": Bound(0, 0.5, "m", lo_open=True), "separation": Bound(0, 2, "m", lo_open=True),
    **{k: _HUE for k in ("red_hue_max", "red_hue_min", "blue_hue_min", "blue_hue_max",
                         "yellow_hue_min", "yellow_hue_max")},
    "saturation_min": _LEVEL, "value_min": _LEVEL,
    "area_ratio_min": Bound(0, 1, lo_open=True, hi_open=True), "area_ratio_max": Bound(1, 100, lo_open=True),
    "separation_tolerance": Bound(0, 1, lo_open=True, hi_open=True),
    "roi_margin": Bound(0, 1, "m", lo_open=True),
}  # fmt: skip


def _check_frame(frame) -> np.ndarray:
    if not isinstance(frame, np.ndarray) or frame.ndim != 3 or frame.shape[2] != 3 or frame.dtype != np.uint8:
        raise ValueError("frame must be an HxWx3 uint8 BGR image")
    return frame


@dataclass(frozen=True)
class Pose:
    """A measured planar pose: ``x, y`` in tank metres, heading ``psi`` in rad in (-pi, pi]."""

    x: float
    y: float
    psi: float

    def as_array(self) -> np.ndarray:
        """``[x, y, psi]``."""
        return np.array([self.x, self.y, self.psi])


# --------------------------------------------------------------------------------------------
# calibration
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class CameraCalibration:
    """Homography between image pixels and tank metres.

    Attributes
    ----------
    corners : tuple of 4 (u, v)
        Pixels of the tank points ``(0,0), (L,0), (L,W), (0,W)`` in that order.
    tank_size : (L, W)
        Enclosed area in m (the paper's 2.3 m x 1.2 m).
    image_size : (width, height)
        Frame size in px that the corners refer to.
    source : str
        Where it came from (error messages).
    """

    corners: tuple
    tank_size: tuple = (2.3, 1.2)
    image_size: tuple = (1280, 720)
    source: str = "<CameraCalibration>"
    _to_tank: np.ndarray = field(init=False, repr=False, compare=False)
    _to_pixels: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        c = np.asarray(self.corners, dtype=float)
        if c.shape != (4, 2) or not np.all(np.isfinite(c)):
            raise ValueError(f"{self.source}: corners must be 4 finite (u, v) pairs, got {self.corners!r}")
        L, W = (float(v) for v in self.tank_size)
        if not (math.isfinite(L) and math.isfinite(W) and L > 0 and W > 0):
            raise ValueError(f"{self.source}: tank_size {self.tank_size!r} must be two positive lengths (m)")
        w, h = self.image_size
        if not (isinstance(w, int) and isinstance(h, int) and w > 0 and h > 0):
            raise ValueError(f"{self.source}: image_size {self.image_size!r} must be two positive ints")
        # a proper quadrilateral: all four turns of the same sign (convex, no three in line)
        turns = [_cross2(c[(k + 1) % 4] - c[k], c[(k + 2) % 4] - c[(k + 1) % 4]) for k in range(4)]
        if not (all(t > 1.0 for t in turns) or all(t < -1.0 for t in turns)):
            raise ValueError(
                f"{self.source}: corners {c.tolist()} do not form a convex quadrilateral in the "
                "order (0,0), (L,0), (L,W), (0,W)"
            )
        tank = np.array([[0.0, 0.0], [L, 0.0], [L, W], [0.0, W]])
        object.__setattr__(self, "corners", tuple(tuple(float(v) for v in p) for p in c))
        object.__setattr__(self, "tank_size", (L, W))
        object.__setattr__(self, "image_size", (w, h))
        H = cv2.getPerspectiveTransform(c.astype(np.float32), tank.astype(np.float32))
        object.__setattr__(self, "_to_tank", H)
        object.__setattr__(self, "_to_pixels", np.linalg.inv(self._to_tank))

    # --- construction ---------------------------------------------------------------------
    @classmethod
    def from_corners(cls, pixel_corners, tank_size=(2.3, 1.2), image_size=(1280, 720)) -> CameraCalibration:
        """Calibration from the pixels of tank points ``(0,0), (L,0), (L,W), (0,W)`` (4x2)."""
        return cls(corners=tuple(map(tuple, np.asarray(pixel_corners, dtype=float))),
                   tank_size=tuple(tank_size), image_size=tuple(image_size))  # fmt: skip

    @classmethod
    def load(cls, path=None) -> CameraCalibration:
        """Read the calibration from a ``data/camera.toml``-style file (default: that file)."""
        return load_camera_file(path)[0]

    @classmethod
    def default(cls) -> CameraCalibration:
        """The calibration in ``data/camera.toml``."""
        return cls.load()

    def save(self, path, spec: MarkerSpec | None = None) -> Path:
        """Write this calibration (and ``spec``, default :meth:`MarkerSpec.default`) as TOML."""
        return save_camera_file(path, self, spec if spec is not None else MarkerSpec.default())

    @classmethod
    def from_boundary_lines(cls, frame_bgr: np.ndarray, spec: MarkerSpec | None = None,
                            tank_size=(2.3, 1.2)) -> CameraCalibration:  # fmt: skip
        """Find the tank corners from the yellow boundary lines of an overhead frame.

        The yellow mask's outer contour and its inner hole are each reduced to a quadrilateral;
        the boundary (the lines' centre) corners are the means of matching outer and inner
        corners. The tank origin ``(0,0)`` is taken as the corner nearest the image's bottom
        left, ``(L,0)`` the next one counter-clockwise on screen (bottom right), as in the
        default set-up of ``data/camera.toml``; pass the corners to :meth:`from_corners`
        yourself for another orientation.

        Raises
        ------
        ValueError
            When no closed yellow quadrilateral is found.
        """
        spec = spec if spec is not None else MarkerSpec.default()
        frame = _check_frame(frame_bgr)
        hsv = cv2.cvtColor(frame, cv2.COLOR_BGR2HSV)
        mask = cv2.inRange(hsv, (spec.yellow_hue_min, spec.saturation_min, spec.value_min),
                           (spec.yellow_hue_max, 255, 255))  # fmt: skip
        mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, np.ones((5, 5), np.uint8))
        contours, hierarchy = cv2.findContours(mask, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_NONE)
        if not contours:
            raise ValueError("from_boundary_lines: no yellow pixels found")
        outer_idx = max(
            (k for k in range(len(contours)) if hierarchy[0][k][3] < 0),
            key=lambda k: cv2.contourArea(contours[k]),
        )
        holes = [k for k in range(len(contours)) if hierarchy[0][k][3] == outer_idx]
        if not holes:
            raise ValueError("from_boundary_lines: the yellow lines do not enclose an area")
        inner_idx = max(holes, key=lambda k: cv2.contourArea(contours[k]))
        quads = []
        for k in (outer_idx, inner_idx):
            quad = _quadrilateral(contours[k])
            if quad is None:
                raise ValueError("from_boundary_lines: the yellow boundary is not a quadrilateral")
            quads.append(_order_corners(quad))
        corners = 0.5 * (quads[0] + quads[1])
        h, w = frame.shape[:2]
        return cls.from_corners(corners, tank_size=tank_size, image_size=(w, h))

    # --- mapping --------------------------------------------------------------------------
    def to_tank(self, px) -> np.ndarray:
        """Tank coordinates in m of pixel(s) ``px`` (shape (2,) or (n, 2))."""
        return _apply(self._to_tank, px)

    def to_pixels(self, xy) -> np.ndarray:
        """Pixel coordinates of tank point(s) ``xy`` in m (shape (2,) or (n, 2))."""
        return _apply(self._to_pixels, xy)

    def area_scale(self, px) -> np.ndarray:
        """Local area scale ``|det d(tank)/d(pixel)|`` in m^2 per px^2 at pixel(s) ``px``."""
        p = np.atleast_2d(np.asarray(px, dtype=float))
        H = self._to_tank
        w = H[2, 0] * p[:, 0] + H[2, 1] * p[:, 1] + H[2, 2]
        # the Jacobian determinant of a homography is det(H) / w^3
        out = np.abs(np.linalg.det(H) / w**3)
        return out if np.ndim(px) == 2 else out[0]

    @property
    def homography(self) -> np.ndarray:
        """The 3x3 matrix mapping homogeneous pixels to homogeneous tank metres."""
        return self._to_tank.copy()


def _cross2(a, b):
    """z-component of the cross product of 2-vectors (broadcasting over leading axes)."""
    a, b = np.asarray(a), np.asarray(b)
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def _apply(H: np.ndarray, pts) -> np.ndarray:
    p = np.asarray(pts, dtype=float)
    if p.shape[-1] != 2 or p.ndim not in (1, 2):
        raise ValueError(f"points must have shape (2,) or (n, 2), got {p.shape}")
    q = np.atleast_2d(p)
    den = H[2, 0] * q[:, 0] + H[2, 1] * q[:, 1] + H[2, 2]
    out = np.stack(
        [(H[0, 0] * q[:, 0] + H[0, 1] * q[:, 1] + H[0, 2]) / den,
         (H[1, 0] * q[:, 0] + H[1, 1] * q[:, 1] + H[1, 2]) / den], axis=-1,
    )  # fmt: skip
    return out if p.ndim == 2 else out[0]


def _quadrilateral(contour) -> np.ndarray | None:
    hull = cv2.convexHull(contour)
    peri = cv2.arcLength(hull, True)
    for eps in (0.01, 0.02, 0.03, 0.05):
        approx = cv2.approxPolyDP(hull, eps * peri, True)
        if len(approx) == 4:
            return _refine_quad(contour.reshape(-1, 2).astype(float), approx.reshape(4, 2).astype(float))
    return None


def _refine_quad(points: np.ndarray, quad: np.ndarray) -> np.ndarray:
    """Fit a line to the contour points near each side and intersect neighbouring lines."""
    lines = []
    for k in range(4):
        a, b = quad[k], quad[(k + 1) % 4]
        d = b - a
        length = np.hypot(*d)
        t = ((points - a) @ d) / length**2
        dist = np.abs(_cross2(d, points - a)) / length
        sel = points[(t > 0.1) & (t < 0.9) & (dist < 4.0)]
        if len(sel) < 10:
            return quad
        vx, vy, x0, y0 = cv2.fitLine(sel.astype(np.float32), cv2.DIST_L2, 0, 0.01, 0.01).ravel()
        lines.append((np.array([x0, y0], float), np.array([vx, vy], float)))
    out = np.empty((4, 2))
    for k in range(4):
        (p1, d1), (p2, d2) = lines[k - 1], lines[k]
        A = np.column_stack([d1, -d2])
        s = np.linalg.solve(A, p2 - p1)
        out[k] = p1 + s[0] * d1
    return out


def _order_corners(quad: np.ndarray) -> np.ndarray:
    """Order as bottom-left, bottom-right, top-right, top-left on screen (v grows downwards)."""
    centre = quad.mean(axis=0)
    # angle on screen with v up, counter-clockwise from +u
    ang = np.arctan2(-(quad[:, 1] - centre[1]), quad[:, 0] - centre[0])
    q = quad[np.argsort(ang)]  # counter-clockwise on screen, starting near -pi (left)
    start = int(np.argmin(q[:, 0] - q[:, 1]))  # bottom-left: small u, large v
    return np.roll(q, -start, axis=0)


# --------------------------------------------------------------------------------------------
# marker settings
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class MarkerSpec:
    """Marker geometry (m), HSV thresholds (OpenCV units) and blob gating (``data/camera.toml``).

    Red wraps around hue 0, so it is the union of ``[0, red_hue_max]`` and
    ``[red_hue_min, 180]``. Blob gating: a blob's area in m^2 (pixels times the calibration's
    local area scale) over ``pi diameter^2 / 4`` must lie in ``[area_ratio_min,
    area_ratio_max]``; the red-blue distance must be ``separation * (1 +- separation_tolerance)``.
    ``roi_margin`` (m) sizes the region searched around the last pose.
    """

    diameter: float
    separation: float
    red_hue_max: float
    red_hue_min: float
    blue_hue_min: float
    blue_hue_max: float
    yellow_hue_min: float
    yellow_hue_max: float
    saturation_min: float
    value_min: float
    area_ratio_min: float
    area_ratio_max: float
    separation_tolerance: float
    roi_margin: float
    source: str = "<MarkerSpec>"

    def __post_init__(self):
        def fail(name, bound):
            raise ParameterError(f"{self.source}: {name} = {getattr(self, name)!r} {bound}")

        for f in fields(self):
            if f.name != "source":
                v = getattr(self, f.name)
                if not isinstance(v, int | float) or not math.isfinite(v):
                    fail(f.name, "must be a finite number")
        for name in ("diameter", "separation", "roi_margin"):
            if getattr(self, name) <= 0:
                fail(name, "must be > 0 m")
        if self.separation <= self.diameter:
            fail("separation", f"must exceed the marker diameter {self.diameter} m")
        for name in ("red_hue_max", "red_hue_min", "blue_hue_min", "blue_hue_max",
                     "yellow_hue_min", "yellow_hue_max"):  # fmt: skip
            if not 0 <= getattr(self, name) <= 180:
                fail(name, "must be an OpenCV hue in [0, 180]")
        if not self.red_hue_max < self.yellow_hue_min <= self.yellow_hue_max < self.blue_hue_min:
            fail("yellow_hue_min",
                 "must satisfy red_hue_max < yellow_hue_min <= yellow_hue_max < blue_hue_min")  # fmt: skip
        if not self.blue_hue_min <= self.blue_hue_max < self.red_hue_min:
            fail("blue_hue_max", "must satisfy blue_hue_min <= blue_hue_max < red_hue_min")
        for name in ("saturation_min", "value_min"):
            if not 0 <= getattr(self, name) <= 255:
                fail(name, "must be in [0, 255]")
        if not 0 < self.area_ratio_min < 1 < self.area_ratio_max:
            fail("area_ratio_min", "must satisfy 0 < area_ratio_min < 1 < area_ratio_max")
        if not 0 < self.separation_tolerance < 1:
            fail("separation_tolerance", "must be in (0, 1)")

    @classmethod
    def load(cls, path=None) -> MarkerSpec:
        """Read the marker settings from a ``data/camera.toml``-style file (default: that file)."""
        return load_camera_file(path)[1]

    @classmethod
    def default(cls) -> MarkerSpec:
        """The settings in ``data/camera.toml``."""
        return cls.load()

    @property
    def marker_area(self) -> float:
        """Area of one marker disc in m^2."""
        return math.pi * self.diameter**2 / 4


_SPEC_FIELDS = [f.name for f in fields(MarkerSpec) if f.name != "source"]


def load_camera_file(path=None) -> tuple[CameraCalibration, MarkerSpec]:
    """Read a camera file (default ``data/camera.toml``) strictly (``load_toml_table``).

    Raises
    ------
    ParameterError
        On a missing or unknown key, a non-number, or an invalid value (naming the file).
    """
    path = Path(path) if path is not None else data_path("camera.toml")
    v = load_toml_table(path, _SCHEMA)
    for key in ("width", "height"):
        if v[key] != int(v[key]):
            raise ParameterError(f"{path}: [image] {key} = {v[key]!r} must be a whole number of pixels")
    check_bounds(path, v, _BOUNDS, schema_keys(_SCHEMA))
    corners = [(v[f"p{k}_u"], v[f"p{k}_v"]) for k in range(4)]
    try:
        cal = CameraCalibration(corners=tuple(corners), tank_size=(v["length"], v["tank_width"]),
                                image_size=(int(v["width"]), int(v["height"])), source=str(path))  # fmt: skip
    except ValueError as exc:
        raise ParameterError(str(exc)) from None
    spec = MarkerSpec(**{name: v[name] for name in _SPEC_FIELDS}, source=str(path))
    return cal, spec


def save_camera_file(path, calibration: CameraCalibration, spec: MarkerSpec) -> Path:
    """Write ``calibration`` and ``spec`` in the ``data/camera.toml`` layout; returns the path."""
    path = Path(path)
    c = calibration.corners
    lines = [
        "# Camera calibration and marker tracker settings (fishlab.hardware.vision.save_camera_file).",
        "# Corners: pixels of the tank points (0,0), (L,0), (L,W), (0,W).",
        "",
        "[image]",
        f"width = {calibration.image_size[0]}",
        f"height = {calibration.image_size[1]}",
        "",
        "[tank]",
        f"length = {calibration.tank_size[0]!r}",
        f"width = {calibration.tank_size[1]!r}",
        "",
        "[corners]",
        *[f"p{k}_{'uv'[j]} = {c[k][j]!r}" for k in range(4) for j in range(2)],
        "",
        "[markers]",
        f"diameter = {spec.diameter!r}",
        f"separation = {spec.separation!r}",
    ]
    for section in ("thresholds", "gating"):
        lines += ["", f"[{section}]"] + [f"{k} = {getattr(spec, k)!r}" for k in _SCHEMA[section]]
    path.write_text("\n".join(lines) + "\n")
    return path
