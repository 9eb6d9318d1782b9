"""Cameras: a synthetic overhead camera of the tank, and recorded video read like a camera.

:class:`SyntheticCamera` renders 1280x720 BGR frames of the paper's set-up (section IV-A,
Fig. 3): the enclosed 2.3 m x 1.2 m area with its yellow boundary lines seen through a
perspective camera (the homography of a :class:`~fishlab.hardware.vision.CameraCalibration`), and the
robot from a pose: body, pectoral fins, a red anterior and a blue posterior marker (geometry of
:class:`~fishlab.hardware.vision.MarkerSpec`, both from ``data/camera.toml``). Optional sensor effects:
Gaussian pixel noise, blur, JPEG compression. Shapes are drawn as anti-aliased polygons with
sub-pixel vertices, so rendered marker centroids sit where the pose puts them. Like machine-vision
cameras that embed a frame counter in the first pixels of every image, it writes its frame count
into the first :data:`STAMP_PIXELS` pixels of row 0 (grey levels, far outside the tank): two frames
it renders are never identical, even of a robot at rest without noise, so a repeated frame is
always a fault of the source (:class:`fishlab.hardware.live.Session` treats it as a camera outage).

:class:`VideoCamera` reads a recorded file (or a device index) through ``cv2.VideoCapture``
with the same ``read() -> frame | None`` interface, so a session or a benchmark can replay it.
:func:`render_tank_view` draws the tank view used for the paper's Fig. 3.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Protocol

import cv2
import numpy as np
from scipy.special import ndtri

from fishlab.hardware.vision import CameraCalibration, MarkerSpec, Pose
from fishlab.params import RobotParams

__all__ = [
    "STAMP_PIXELS",
    "Camera",
    "SyntheticCamera",
    "VideoCamera",
    "render_tank_view",
    "write_video",
]

# BGR colours of the scene (the HSV thresholds in data/camera.toml separate them):
_FLOOR = (70, 72, 78)  # outside the enclosed area, dark grey
_WATER = (158, 150, 132)  # low-saturation blue-grey (S ~ 0.16)
_YELLOW = (20, 215, 235)  # boundary lines, hue ~ 27 (OpenCV)
_BODY = (205, 208, 210)  # white-grey shell
_FIN = (95, 100, 105)
_RED = (40, 35, 215)  # hue ~ 179/0
_BLUE = (205, 85, 25)  # hue ~ 108
_LINE_WIDTH = 0.025  # m, the boundary lines' width on the tank floor
_SUB = 4  # bits of sub-pixel precision for cv2.fillPoly (coordinates times 16)
#: Pixels of row 0 that hold a :class:`SyntheticCamera` frame's counter (one byte each, grey).
STAMP_PIXELS = 8


class Camera(Protocol):
    """What a session reads frames from."""

    def read(self) -> np.ndarray | None:
        """The next BGR frame, or None when there is none (end of file, camera gone)."""
        ...

    def close(self) -> None:
        """Release the device or file."""
        ...


def _poly(img, cal: CameraCalibration, xy: np.ndarray, color) -> None:
    px = cal.to_pixels(xy)
    pts = np.round(px * (1 << _SUB)).astype(np.int32)
    cv2.fillPoly(img, [pts], color, lineType=cv2.LINE_AA, shift=_SUB)


def _disc(centre, radius: float, n: int = 48) -> np.ndarray:
    a = np.linspace(0.0, 2 * math.pi, n, endpoint=False)
    return np.column_stack([centre[0] + radius * np.cos(a), centre[1] + radius * np.sin(a)])


def _ellipse(centre, psi: float, half_len: float, half_width: float, n: int = 64) -> np.ndarray:
    a = np.linspace(0.0, 2 * math.pi, n, endpoint=False)
    ex, ey = half_len * np.cos(a), half_width * np.sin(a)
    c, s = math.cos(psi), math.sin(psi)
    return np.column_stack([centre[0] + c * ex - s * ey, centre[1] + s * ex + c * ey])


def _body_to_tank(pose: Pose, pts: np.ndarray) -> np.ndarray:
    c, s = math.cos(pose.psi), math.sin(pose.psi)
    return np.column_stack([pose.x + c * pts[:, 0] - s * pts[:, 1], pose.y + s * pts[:, 0] + c * pts[:, 1]])


class SyntheticCamera:
    """Overhead camera of the tank rendering the robot at a pose.

    Parameters
    ----------
    calibration : CameraCalibration, optional
        The camera's view (default ``data/camera.toml``); frames have its ``image_size``.
    spec : MarkerSpec, optional
        Marker diameter and separation (default ``data/camera.toml``).
    robot : RobotParams, optional
        Body length and width, fin span, offset and bias for the drawing (default the paper's).
    pose_source : callable, optional
        ``pose_source() -> Pose | None``; :meth:`read` renders that pose (e.g. the emulator's
        plant). None renders the empty tank.
    noise_std : float
        Gaussian pixel noise, standard deviation in grey levels (0 = none), independent per
        pixel, channel and frame, rounded to whole grey levels.
    blur_sigma : float
        Gaussian blur in px (0 = none), applied before the noise (optics, motion).
    jpeg_quality : int, optional
        Re-encode as JPEG at this quality (1..100) after the noise, like a USB webcam's MJPEG.
    rng : numpy.random.Generator, optional
        Noise source; default ``default_rng(0)`` (same frames for the same calls).
    """

    def __init__(self, calibration: CameraCalibration | None = None, spec: MarkerSpec | None = None,
                 robot: RobotParams | None = None, pose_source: Callable[[], Pose | None] | None = None,
                 noise_std: float = 0.0, blur_sigma: float = 0.0, jpeg_quality: int | None = None,
                 rng: np.random.Generator | None = None):  # fmt: skip
        self.calibration = calibration if calibration is not None else CameraCalibration.default()
        self.spec = spec if spec is not None else MarkerSpec.default()
        self.robot = robot if robot is not None else RobotParams.paper()
        for name, value in (("noise_std", noise_std), ("blur_sigma", blur_sigma)):
            if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0):
                raise ValueError(f"SyntheticCamera: {name} = {value!r} must be a finite number >= 0")
        if jpeg_quality is not None and not (isinstance(jpeg_quality, int) and 1 <= jpeg_quality <= 100):
            raise ValueError(f"SyntheticCamera: jpeg_quality = {jpeg_quality!r} must be an int in [1, 100]")
        self.noise_std = float(noise_std)
        self.blur_sigma = float(blur_sigma)
        self.jpeg_quality = jpeg_quality
        self.pose_source = pose_source
        self.rng = rng if rng is not None else np.random.default_rng(0)
        q = (np.arange(65536) + 0.5) / 65536
        self._noise_lut = np.round(self.noise_std * ndtri(q)).astype(np.int16)
        self._background = self._render_background()
        #: Frames rendered with a stamp so far (the next frame's counter).
        self.frames = 0

    # --- scene ----------------------------------------------------------------------------
    def _render_background(self) -> np.ndarray:
        cal = self.calibration
        w, h = cal.image_size
        img = np.empty((h, w, 3), np.uint8)
        img[:] = _FLOOR
        L, W = cal.tank_size
        m = 0.15  # water beyond the lines, m
        _poly(img, cal, np.array([[-m, -m], [L + m, -m], [L + m, W + m], [-m, W + m]]), _WATER)
        d = _LINE_WIDTH / 2
        outer = np.array([[-d, -d], [L + d, -d], [L + d, W + d], [-d, W + d]])
        inner = np.array([[d, d], [L - d, d], [L - d, W - d], [d, W - d]])
        for k in range(4):  # four bands, each a quadrilateral between outer and inner corners
            band = np.array([outer[k], outer[(k + 1) % 4], inner[(k + 1) % 4], inner[k]])
            _poly(img, cal, band, _YELLOW)
        return img

    def draw_robot(self, img: np.ndarray, pose: Pose, markers: str = "both") -> None:
        """Draw the robot at ``pose`` into ``img`` in place.

        ``markers``: ``"both"``, ``"red"``, ``"blue"`` or ``"none"`` (which markers are visible,
        e.g. to test occlusion).
        """
        if markers not in ("both", "red", "blue", "none"):
            raise ValueError(f"markers = {markers!r} must be 'both', 'red', 'blue' or 'none'")
        for name, value in (("x", pose.x), ("y", pose.y), ("psi", pose.psi)):
            if not math.isfinite(value):
                raise ValueError(f"pose.{name} = {value!r} must be finite")
        cal, rb, s = self.calibration, self.robot, self.spec
        g = rb.gamma0
        for sign in (-1.0, 1.0):  # right fin (y < 0), left fin mirrored
            pivot = np.array([0.0, sign * rb.fin_offset])
            span = np.array([math.cos(g), sign * math.sin(g)]) * rb.fin_span
            normal = np.array([-span[1], span[0]]) / rb.fin_span * 0.006
            fin = np.array([pivot - normal, pivot + span - normal, pivot + span + normal, pivot + normal])
            _poly(img, cal, _body_to_tank(pose, fin), _FIN)
        body = _ellipse((0.0, 0.0), 0.0, rb.body_length / 2, rb.body_height / 2)
        _poly(img, cal, _body_to_tank(pose, body), _BODY)
        r = s.diameter / 2
        if markers in ("both", "red"):
            _poly(img, cal, _body_to_tank(pose, _disc((s.separation / 2, 0.0), r)), _RED)
        if markers in ("both", "blue"):
            _poly(img, cal, _body_to_tank(pose, _disc((-s.separation / 2, 0.0), r)), _BLUE)

    def render(self, pose: Pose | None, markers: str = "both", effects: bool = True,
               stamp: bool = True) -> np.ndarray:  # fmt: skip
        """A BGR frame with the robot at ``pose`` (None: empty tank); sensor effects applied
        when ``effects``; the frame counter written into row 0 when ``stamp`` (after the
        effects, as a camera's embedded frame information)."""
        img = self._background.copy()
        if pose is not None:
            self.draw_robot(img, pose, markers)
        if effects:
            img = self.apply_effects(img)
        if stamp:
            count = np.frombuffer(self.frames.to_bytes(STAMP_PIXELS, "little"), np.uint8)
            img[0, :STAMP_PIXELS] = count[:, None]
            self.frames += 1
        return img

    def apply_effects(self, img: np.ndarray) -> np.ndarray:
        """Blur, then noise, then JPEG, as configured."""
        if self.blur_sigma > 0:
            img = cv2.GaussianBlur(img, (0, 0), self.blur_sigma)
        if self.noise_std > 0:
            # Gaussian noise by inverse-CDF lookup of 16 random bits per sample, rounded to
            # grey levels (the frame is 8-bit anyway): several times faster than
            # standard_normal on a 1280x720x3 frame, exact std, tails to 4.3 sigma.
            u = np.frombuffer(self.rng.bytes(2 * img.size), dtype=np.uint16).reshape(img.shape)
            img = cv2.add(img, self._noise_lut[u], dtype=cv2.CV_8U)  # saturates at 0 and 255
        if self.jpeg_quality is not None:
            ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality])
            if not ok:  # pragma: no cover - OpenCV always encodes a uint8 image
                raise RuntimeError("JPEG encoding failed")
            img = cv2.imdecode(buf, cv2.IMREAD_COLOR)
        return img

    # --- Camera protocol --------------------------------------------------------------------
    def read(self) -> np.ndarray:
        """Render the pose given by ``pose_source`` (the empty tank without one)."""
        pose = self.pose_source() if self.pose_source is not None else None
        return self.render(pose)

    def close(self) -> None:
        """Nothing to release."""


class VideoCamera:
    """A recorded video file (or a camera index) read through ``cv2.VideoCapture``.

    ``read()`` returns the next BGR frame, None at the end; iterate for all frames. Use as a
    context manager or call :meth:`close`.

    Raises
    ------
    ValueError
        When the source cannot be opened.
    """

    def __init__(self, source: str | int):
        self.source = source
        self._cap = cv2.VideoCapture(source if isinstance(source, int) else str(source))
        if not self._cap.isOpened():
            self._cap.release()
            raise ValueError(f"VideoCamera: cannot open {source!r}")

    @property
    def fps(self) -> float:
        """Frames per second reported by the file or device (0 if unknown)."""
        return float(self._cap.get(cv2.CAP_PROP_FPS))

    @property
    def frame_count(self) -> int:
        """Number of frames in a file (-1 or 0 if unknown)."""
        return int(self._cap.get(cv2.CAP_PROP_FRAME_COUNT))

    def read(self) -> np.ndarray | None:
        """The next frame (BGR, uint8), or None when the file ends or the device fails."""
        if not self._cap.isOpened():
            return None
        ok, frame = self._cap.read()
        return frame if ok else None

    def __iter__(self):
        while (frame := self.read()) is not None:
            yield frame

    def close(self) -> None:
        """Release the file or device."""
        self._cap.release()

    def __enter__(self) -> VideoCamera:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def write_video(path, frames: Sequence[np.ndarray], fps: float = 30.0) -> None:
    """Write BGR frames to a Motion-JPEG ``.avi`` file (OpenCV's built-in codec)."""
    frames = list(frames)
    if not frames:
        raise ValueError("write_video: no frames")
    h, w = frames[0].shape[:2]
    out = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), float(fps), (w, h))
    if not out.isOpened():
        raise ValueError(f"write_video: cannot write {path}")
    try:
        for f in frames:
            out.write(f)
    finally:
        out.release()


def render_tank_view(pose: Pose | None = None, trajectory=None, reference=None,
                     calibration: CameraCalibration | None = None, spec: MarkerSpec | None = None,
                     robot: RobotParams | None = None) -> np.ndarray:  # fmt: skip
    """The overhead camera's view of the set-up (Fig. 3), as an RGB image for ``imshow``.

    Parameters
    ----------
    pose : Pose, optional
        Where to draw the robot.
    trajectory, reference : array_like (n, 2), optional
        Tank-metre paths drawn as polylines (trajectory white, reference dashed green-ish).
    calibration, spec, robot : optional
        Defaults from ``data/camera.toml`` and ``data/robot.toml``.
    """
    cam = SyntheticCamera(calibration, spec, robot)
    img = cam.render(None, effects=False, stamp=False)
    cal = cam.calibration
    for path, color, dashed in ((reference, (120, 220, 120), True), (trajectory, (255, 255, 255), False)):
        if path is None:
            continue
        xy = np.asarray(path, dtype=float)
        if xy.ndim != 2 or xy.shape[1] != 2 or not np.all(np.isfinite(xy)):
            raise ValueError("paths must be finite arrays of shape (n, 2) in tank metres")
        pts = np.round(cal.to_pixels(xy) * (1 << _SUB)).astype(np.int32)
        if dashed:
            for k in range(0, len(pts) - 1, 2):
                cv2.polylines(img, [pts[k : k + 2]], False, color, 2, cv2.LINE_AA, _SUB)
        else:
            cv2.polylines(img, [pts], False, color, 2, cv2.LINE_AA, _SUB)
    if pose is not None:
        cam.draw_robot(img, pose)
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
