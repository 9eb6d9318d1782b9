"""Overhead-camera pose measurement: tank calibration and the red/blue marker tracker.

Section IV-A of the paper: an overhead camera films the robot in a 2.3 m x 1.2 m enclosed area
(yellow boundary lines); an image-processing step finds the red (anterior) and blue (posterior)
markers on top of the robot; the robot's position is their midpoint and its heading the
direction from the posterior to the anterior marker. This module does that with OpenCV:

* :class:`CameraCalibration` — the plane homography between image pixels and tank metres,
  from the four pixels of the tank corners (a perspective view in general), saved to and
  loaded from ``data/camera.toml``; optionally found from the yellow boundary lines.
* :class:`MarkerSpec` — marker geometry, HSV thresholds and gating (the same file).
* :class:`MarkerTracker` — ``locate(frame_bgr) -> Pose | None``.

Frames: tank X along the 2.3 m side, Y along the 1.2 m side, heading ``psi`` counter-clockwise
from +X (the plant's ``(X, Y, psi)``). Pixels: ``u`` right, ``v`` down, pixel centres at
integer coordinates (OpenCV). The markers are treated as lying in the plane of the boundary
lines (their height above the water is neglected: a parallax of a few mm under a camera ~2 m up).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from fishlab.calibration import (
    CameraCalibration,
    MarkerSpec,
    Pose,
    _check_frame,
    load_camera_file,
    save_camera_file,
)

__all__ = [
    "CameraCalibration",
    "MarkerSpec",
    "MarkerTracker",
    "Pose",
    "TrackerStats",
    "load_camera_file",
    "save_camera_file",
]

# --------------------------------------------------------------------------------------------
# tracker
# --------------------------------------------------------------------------------------------
@dataclass
class TrackerStats:
    """Counters of a :class:`MarkerTracker`: frames seen, poses found, region-of-interest hits
    (the pose found around the last one), full-frame searches (it was not), and rejections:
    marker missing, pair implausible, frames with more than one plausible pair (ambiguous),
    and blobs dropped because they touch the edge of the searched window (clipped)."""

    frames: int = 0
    found: int = 0
    roi_hits: int = 0
    full_searches: int = 0
    missing: int = 0
    implausible: int = 0
    ambiguous: int = 0
    clipped: int = 0


_KERNEL = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (3, 3))


class MarkerTracker:
    """Red/blue marker tracker: ``locate(frame_bgr) -> Pose | None``.

    Per frame: convert to HSV, threshold red (two hue ranges) and blue, open the masks
    (3x3 ellipse) against speckle, take connected components, keep blobs whose area in m^2
    fits the marker disc and that do not touch the edge of the searched window (a clipped
    blob's centroid is off), and pair red with blue blobs at the expected separation. Exactly
    one plausible pair gives the pose: position the midpoint of the two centroids (each mapped
    to tank metres through the homography), heading ``atan2`` of blue -> red. No marker, no
    plausible pair, or more than one: ``None`` (never a guess).

    Every frame is searched whole at half resolution for the plausible pairs, so that a frame
    with two (the robot and a decoy, or two robots) gives ``None`` whatever the tracker saw
    before, exactly as a fresh tracker does; the tracker never stays on a pair because it had
    it last. The pose itself is measured at full resolution in a region of interest: around
    the last pose when the pair found there is the one of the whole frame, else around the
    half-resolution pair (and, should that fail, in the whole frame at full resolution). A
    lone pair in view is taken as the robot: a decoy alone cannot be told from it (the pose
    is then the decoy's until the robot's markers are back in view, then ``None``). Call
    :meth:`reset` when the camera was out (the session does).

    Parameters
    ----------
    calibration : CameraCalibration
    spec : MarkerSpec, optional
        Default ``data/camera.toml``.
    use_roi : bool
        Measure around the last pose first (default True).
    """

    def __init__(self, calibration: CameraCalibration, spec: MarkerSpec | None = None, use_roi: bool = True):
        if not isinstance(calibration, CameraCalibration):
            raise ValueError("MarkerTracker needs a CameraCalibration")
        self.calibration = calibration
        self.spec = spec if spec is not None else MarkerSpec.default()
        self.use_roi = use_roi
        self.stats = TrackerStats()
        self.last_pose: Pose | None = None

    def reset(self) -> None:
        """Forget the last pose (the next pose is measured around the whole frame's pair)."""
        self.last_pose = None

    def locate(self, frame_bgr: np.ndarray) -> Pose | None:
        """The robot's pose in tank metres and rad, or None when the markers are not found or
        more than one plausible pair is in view."""
        frame = _check_frame(frame_bgr)
        h, w = frame.shape[:2]
        if (w, h) != tuple(self.calibration.image_size):
            raise ValueError(
                f"frame is {w}x{h} px but the calibration is for "
                f"{self.calibration.image_size[0]}x{self.calibration.image_size[1]}"
            )
        st = self.stats
        st.frames += 1
        pairs, why = self._search(frame, None, scale=2)  # every plausible pair in view
        pose = None
        if len(pairs) > 1:
            why = "ambiguous"
        else:
            if self.use_roi and self.last_pose is not None:
                near, _ = self._search_roi(frame, self.last_pose)
                if len(near) == 1 and (not pairs or self._same(near[0], pairs[0])):
                    pose = near[0]
                    st.roi_hits += 1
                elif len(near) == 1:
                    why = "ambiguous"  # one pair here, another one in the whole frame
            if pose is None and why != "ambiguous":
                st.full_searches += 1
                if pairs:
                    near, why = self._search_roi(frame, pairs[0])
                    if len(near) != 1:  # the refinement failed: the whole frame at full resolution
                        near, why = self._search(frame, None, scale=1)
                    if len(near) == 1:
                        pose = near[0]
                    elif len(near) > 1:
                        why = "ambiguous"
        if pose is None:
            if why == "missing":
                st.missing += 1
            elif why == "ambiguous":
                st.ambiguous += 1
            else:
                st.implausible += 1
        self.last_pose = pose
        if pose is not None:
            st.found += 1
        return pose

    # --- internals ------------------------------------------------------------------------
    def _same(self, a: Pose, b: Pose) -> bool:
        """True when two pair poses are the same pair (centres within half a separation)."""
        return math.hypot(a.x - b.x, a.y - b.y) <= self.spec.separation / 2

    def _search_roi(self, frame, around: Pose):
        s = self.spec
        r = s.separation / 2 + s.roi_margin
        xs = around.x + np.array([-r, r, r, -r])
        ys = around.y + np.array([-r, -r, r, r])
        px = self.calibration.to_pixels(np.column_stack([xs, ys]))
        h, w = frame.shape[:2]
        if not np.all(np.isfinite(px)):
            return [], "missing"
        u0 = int(max(0, math.floor(px[:, 0].min()) - 2))
        u1 = int(min(w, math.ceil(px[:, 0].max()) + 3))
        v0 = int(max(0, math.floor(px[:, 1].min()) - 2))
        v1 = int(min(h, math.ceil(px[:, 1].max()) + 3))
        if u1 - u0 < 4 or v1 - v0 < 4:
            return [], "missing"
        return self._search(frame, (u0, v0, u1, v1), scale=1)

    def _blobs(self, mask: np.ndarray, offset, scale: int) -> np.ndarray:
        """Centroids (full-resolution pixels) of the mask's blobs whose area fits a marker and
        that do not touch the mask's edge (clipped by the window or the image: off-centre).

        Blobs are outer contours; each one's pixel count and centroid are the binary moments of
        the mask inside the contour (as connected-component statistics, but much faster).
        """
        mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, _KERNEL)
        contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        H, W = mask.shape[:2]
        out = []
        for c in contours:
            x, y, w, h = cv2.boundingRect(c)
            local = np.zeros((h, w), np.uint8)
            cv2.drawContours(local, [c - np.array([x, y], np.int32)], -1, 255, -1)
            m = cv2.moments(cv2.bitwise_and(mask[y : y + h, x : x + w], local), binaryImage=True)
            if m["m00"] <= 0:
                continue
            cu = (x + m["m10"] / m["m00"]) * scale + (scale - 1) / 2 + offset[0]
            cv = (y + m["m01"] / m["m00"]) * scale + (scale - 1) / 2 + offset[1]
            area_m2 = m["m00"] * scale**2 * self.calibration.area_scale((cu, cv))
            ratio = area_m2 / self.spec.marker_area
            if ratio > self.spec.area_ratio_max:
                continue
            if x == 0 or y == 0 or x + w >= W or y + h >= H:
                self.stats.clipped += 1  # part of it may lie outside: its centroid is off
                continue
            if self.spec.area_ratio_min <= ratio:
                out.append((cu, cv))
        return np.array(out, dtype=float).reshape(-1, 2)

    def _search(self, frame, box, scale: int):
        """Plausible red/blue pairs in ``frame[box]`` (whole frame for None) at ``1/scale``
        resolution: ``(list of Pose, why)``, ``why`` ``"missing"`` (a colour without a blob),
        ``"implausible"`` (no pair at the separation) or ``"ok"``."""
        if box is None:
            img, offset = frame, (0, 0)
        else:
            u0, v0, u1, v1 = box
            img, offset = frame[v0:v1, u0:u1], (u0, v0)
        if scale != 1:
            size = (img.shape[1] // scale, img.shape[0] // scale)
            img = cv2.resize(img, size, interpolation=cv2.INTER_AREA)
        s = self.spec
        hsv = cv2.cvtColor(img, cv2.COLOR_BGR2HSV)
        lo_s, lo_v = int(s.saturation_min), int(s.value_min)
        red = cv2.inRange(hsv, (0, lo_s, lo_v), (int(s.red_hue_max), 255, 255))
        red |= cv2.inRange(hsv, (math.ceil(s.red_hue_min), lo_s, lo_v), (180, 255, 255))
        blue = cv2.inRange(hsv, (math.ceil(s.blue_hue_min), lo_s, lo_v), (int(s.blue_hue_max), 255, 255))
        reds = self._blobs(red, offset, scale)
        blues = self._blobs(blue, offset, scale)
        if len(reds) == 0 or len(blues) == 0:
            return [], "missing"
        cal = self.calibration
        r_t = cal.to_tank(reds)
        b_t = cal.to_tank(blues)
        d = np.linalg.norm(r_t[:, None, :] - b_t[None, :, :], axis=-1)
        ok = np.abs(d - s.separation) <= s.separation_tolerance * s.separation
        poses = []
        for i, j in np.argwhere(ok):
            front, back = r_t[i], b_t[j]
            mid = 0.5 * (front + back)
            psi = math.atan2(front[1] - back[1], front[0] - back[0])
            poses.append(Pose(float(mid[0]), float(mid[1]), psi))
        return poses, ("ok" if poses else "implausible")
