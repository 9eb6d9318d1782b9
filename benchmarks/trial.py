"""One closed-loop trial's wall time: a 240 s paper trial against the 2 s target.

    python benchmarks/trial.py [--repeat 3] [--controller backstepping pid]

For each controller: one warm-up trial (numba caches, imports), then ``--repeat`` trials of the
paper's 240 s reference on the fin-resolved plant (fast allocation for backstepping, camera
model and observer in the loop). Prints the median wall time beside the target, and where it
goes: the plant alone, the observer updates, and the controller steps (median step x steps).
For the backstepping trial (the unit of every sweep) it also prints the speed-up over the
0.78 s baseline measured before the allocation kernels were reworked and whether the trial
meets the 3x target (0.26 s), with the load average (``os.getloadavg``) before and after.
Timings on the shared 2-core machine are pessimistic.

BLAS threads: the controllers' small matrix functions (e.g. ``scipy.linalg.expm`` of the 6x6
auxiliary system) run ~100x slower with multithreaded OpenBLAS on a loaded 2-core machine, so
this script pins ``OPENBLAS_NUM_THREADS=1`` (and OMP) before NumPy loads unless they are set;
run ``OPENBLAS_NUM_THREADS=2 python benchmarks/trial.py`` to see the difference.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from fishlab.experiment.simulation import run_trial  # noqa: E402
from fishlab.identification.observer import CameraModel, PoseObserver  # noqa: E402
from fishlab.model import BeatPair, simulate_plant  # noqa: E402
from fishlab.params import RobotParams  # noqa: E402

TARGET_S = 2.0  # s per 240 s trial
#: The backstepping trial's wall time (s) when the 3x speed-up target was set, and the target.
BASELINE_S = {"backstepping": 0.78}
SPEEDUP_TARGET = 3.0


def _parts(trial) -> dict[str, float]:
    robot = RobotParams.paper()
    pair = BeatPair.still(robot)
    start = time.perf_counter()
    simulate_plant(robot, [pair] * int(trial.duration), trial.initial_state)
    plant = time.perf_counter() - start
    poses = CameraModel.default().measure(trial.t, trial.state, np.random.default_rng(0))
    obs = PoseObserver()  # as run_trial calls it: all frames of one control period per call
    per_period = np.searchsorted(trial.t, trial.control_t[1:] + 1e-9, side="right")
    start = time.perf_counter()
    for t, pose in zip(np.split(trial.t, per_period), np.split(poses, per_period), strict=True):
        obs.update_many(t, pose)
    observer = time.perf_counter() - start
    obs = PoseObserver()  # the frame-by-frame path, for reference
    start = time.perf_counter()
    for t, pose in zip(trial.t, poses, strict=True):
        obs.update(t, None if np.isnan(pose[0]) else pose)
    per_frame = time.perf_counter() - start
    return {"plant": plant, "observer": observer, "per_frame": per_frame,
            "controller": float(np.sum(trial.solve_times))}  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--controller", nargs="*", default=["backstepping", "pid"])
    args = parser.parse_args()
    print(f"{'controller':<14}{'trial (s)':>10}{'target (s)':>12}{'plant':>8}{'observer':>10}"
          f"{'(per frame)':>13}{'control':>9}{'step med (ms)':>15}{'baseline (s)':>14}{'speed-up':>10}"
          f"{'3x target (s)':>15}")  # fmt: skip
    load_before = os.getloadavg()
    for name in args.controller:
        run_trial(name, duration=5.0)  # warm-up
        walls, last = [], None
        for k in range(args.repeat):
            last = run_trial(name, seed=k)
            walls.append(last.wall_time)
        parts = _parts(last)
        med = float(np.median(walls))
        flag = "ok" if med <= TARGET_S else "SLOWER"
        base = BASELINE_S.get(name)
        if base is None:
            versus = f"{'-':>14}{'-':>10}{'-':>15}"
        else:
            goal = base / SPEEDUP_TARGET
            versus = (f"{base:>14.2f}{base / med:>9.2f}x{goal:>15.2f}  "
                      f"{'meets 3x' if med <= goal else 'short of 3x'}")  # fmt: skip
        print(f"{name:<14}{med:>10.2f}{TARGET_S:>12.1f}{parts['plant']:>8.2f}{parts['observer']:>10.3f}"
              f"{parts['per_frame']:>13.3f}{parts['controller']:>9.2f}"
              f"{1e3 * np.median(last.solve_times):>15.2f}  {flag:<6}{versus}")  # fmt: skip
    load_after = os.getloadavg()
    print("parts are seconds per trial; 'observer': PoseObserver.update_many once per control period "
          "(as run_trial), '(per frame)': PoseObserver.update per frame (the former path); "
          "'control' is the sum of the controller's step times; 'baseline': the backstepping trial "
          f"when the 3x target was set; trial times: median of {args.repeat} (seeds 0..{args.repeat - 1}); "
          f"load average (1, 5, 15 min) before {tuple(round(x, 2) for x in load_before)}, after "
          f"{tuple(round(x, 2) for x in load_after)}; "
          f"OPENBLAS_NUM_THREADS={os.environ['OPENBLAS_NUM_THREADS']}")


if __name__ == "__main__":
    main()
