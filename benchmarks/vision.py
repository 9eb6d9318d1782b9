"""Marker tracker benchmark: accuracy and time per 1280x720 frame.

Renders frames with the synthetic camera (pixel noise, blur, JPEG artefacts) along a smooth
swimming path across the tank and at random poses, runs ``MarkerTracker.locate`` on each, and
prints the position and heading errors and the milliseconds per frame side by side with the
targets (5 mm, 2 deg, 10 ms). Two modes: tracking (region of interest around the last pose,
full-frame fallback) and full-frame search on every frame (``reset()`` before each frame). In
both, every frame is also searched whole at half resolution, so that a second marker pair in
view (a decoy) gives None.

Run: ``python benchmarks/vision.py [--frames N] [--seed S]``. Timings on a loaded shared
machine are pessimistic.
"""

from __future__ import annotations

import argparse
import math
import time

import cv2
import numpy as np

from fishlab.hardware.camera import SyntheticCamera
from fishlab.hardware.vision import CameraCalibration, MarkerTracker, Pose

TARGETS = {"position_mm": 5.0, "heading_deg": 2.0, "ms_per_frame": 10.0}


def swim_path(n: int, rng: np.random.Generator) -> list[Pose]:
    """A smooth lap of the tank (30 fps), heading along the path plus a wobble."""
    t = np.arange(n) / 30.0
    a = 2 * math.pi * t / max(t[-1], 1e-9)
    x = 1.15 + 0.85 * np.cos(a)
    y = 0.6 + 0.4 * np.sin(2 * a)
    psi = np.arctan2(np.gradient(y), np.gradient(x)) + 0.05 * np.sin(7 * a) + rng.normal(0, 0.01, n)
    return [Pose(float(x[k]), float(y[k]), float(psi[k])) for k in range(n)]


def random_poses(n: int, rng: np.random.Generator) -> list[Pose]:
    xs, ys = rng.uniform(0.12, 2.18, n), rng.uniform(0.12, 1.08, n)
    psis = rng.uniform(-math.pi, math.pi, n)
    return [Pose(float(x), float(y), float(p)) for x, y, p in zip(xs, ys, psis, strict=True)]


def run(poses, cam, tracker, reset_each: bool):
    pos, head, ms, cpu, misses = [], [], [], [], 0
    for p in poses:
        frame = cam.render(p)
        if reset_each:
            tracker.reset()
        t0, c0 = time.perf_counter(), time.process_time()
        q = tracker.locate(frame)
        ms.append(1e3 * (time.perf_counter() - t0))
        cpu.append(1e3 * (time.process_time() - c0))
        if q is None:
            misses += 1
            continue
        pos.append(1e3 * math.hypot(q.x - p.x, q.y - p.y))
        head.append(math.degrees(abs((q.psi - p.psi + math.pi) % (2 * math.pi) - math.pi)))
    return np.array(pos), np.array(head), np.array(ms), np.array(cpu), misses


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--noise", type=float, default=6.0, help="pixel noise std (grey levels)")
    ap.add_argument("--blur", type=float, default=1.2, help="blur sigma (px)")
    ap.add_argument("--jpeg", type=int, default=70, help="JPEG quality")
    ap.add_argument("--cv-threads", type=int, default=None,
                    help="cv2.setNumThreads (default: OpenCV's own choice)")  # fmt: skip
    args = ap.parse_args()
    if args.cv_threads is not None:
        cv2.setNumThreads(args.cv_threads)
    rng = np.random.default_rng(args.seed)
    cal = CameraCalibration.default()
    cam = SyntheticCamera(cal, noise_std=args.noise, blur_sigma=args.blur, jpeg_quality=args.jpeg,
                          rng=np.random.default_rng(args.seed + 1))  # fmt: skip
    print(f"frames 1280x720, noise std {args.noise}, blur sigma {args.blur} px, JPEG quality {args.jpeg}, "
          f"OpenCV threads {cv2.getNumThreads()}")  # fmt: skip
    print(f"{'mode':34s} {'found':>7s} {'pos max/p95 mm':>16s} {'head max/p95 deg':>17s} "
          f"{'wall ms med/p95/max':>20s} {'cpu ms med/p95':>15s}")  # fmt: skip
    for name, poses, reset in (
        ("tracking (ROI + fallback), path", swim_path(args.frames, rng), False),
        ("full-frame search, random poses", random_poses(args.frames, rng), True),
    ):
        tracker = MarkerTracker(cal)
        pos, head, ms, cpu, misses = run(poses, cam, tracker, reset)
        print(f"{name:34s} {len(poses) - misses:4d}/{len(poses):<3d}"
              f" {pos.max():7.2f}/{np.percentile(pos, 95):6.2f}"
              f" {head.max():8.2f}/{np.percentile(head, 95):6.2f}"
              f" {np.median(ms):7.2f}/{np.percentile(ms, 95):5.2f}/{ms.max():5.1f}"
              f"   {np.median(cpu):6.2f}/{np.percentile(cpu, 95):5.2f}")  # fmt: skip
    print(f"{'target':34s} {'all':>7s} {TARGETS['position_mm']:7.2f}{'':7s}"
          f" {TARGETS['heading_deg']:8.2f}{'':7s} {TARGETS['ms_per_frame']:7.2f}")
    print("(wall time includes waiting for a shared CPU; cpu = CPU time of this process, all threads)")


if __name__ == "__main__":
    main()
