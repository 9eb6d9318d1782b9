"""Plant simulation speed: a 240 s fin-resolved run, against the 500x-real-time target.

    python benchmarks/plant.py [--repeat 5]

Prints the wall time of a 240 s run (after one warm-up that compiles the numba kernels), the
speed-up over real time, the same with the tank walls and the servo model on (the closed loop's
default plant, ``data/plant.toml``), and, as the baseline, the same 240 s through SciPy's adaptive
``solve_ivp`` (DOP853, rtol 1e-8) on the Python right-hand side ``plant_rhs`` for 10 s, scaled.
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np
from scipy.integrate import solve_ivp

from fishlab.model import BeatPair, ServoParams, WallParams, plant_rhs, simulate_plant
from fishlab.params import RobotParams

TARGET = 500.0  # x real time


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args()
    robot = RobotParams.paper()
    right = robot.beat(math.radians(30), 3.0)
    left = robot.beat(math.radians(20), 3.0)
    beats = [BeatPair(right, left)] * 240
    x0 = np.zeros(6)
    simulate_plant(robot, beats[:2], x0)  # compile / load the numba cache
    times = []
    for _ in range(args.repeat):
        start = time.perf_counter()
        traj = simulate_plant(robot, beats, x0)
        times.append(time.perf_counter() - start)
    best, median = min(times), float(np.median(times))
    walls, servo = WallParams.default(robot), ServoParams.default()
    x_wall = np.array([1.9, 0.6, 0.0, 0.0, 0.0, 0.0])  # swims into the far wall and stays there
    simulate_plant(robot, beats[:2], x_wall, walls=walls, servo=servo)
    times_full = []
    for _ in range(args.repeat):
        start = time.perf_counter()
        simulate_plant(robot, beats, x_wall, walls=walls, servo=servo)
        times_full.append(time.perf_counter() - start)
    median_full = float(np.median(times_full))

    pair = beats[0]
    start = time.perf_counter()
    x = x0.copy()
    for k in range(10):
        for lo, hi in ((k, k + pair.right.power_time), (k + pair.right.power_time, k + 1.0)):
            x = solve_ivp(lambda t, s: plant_rhs(t, s, pair, robot), (lo, hi - 1e-12), x,
                          method="DOP853", rtol=1e-8, atol=1e-11).y[:, -1]  # fmt: skip
    scipy_240 = (time.perf_counter() - start) * 24.0

    print(f"plant, 240 s run, {len(traj.t)} RK4 steps (dt <= 2.5 ms, aligned with stroke switches)")
    print(f"{'integrator':<38}{'wall time (s)':>14}{'x real time':>14}")
    print(
        f"{'fishlab numba RK4 (median of ' + str(args.repeat) + ')':<38}{median:>14.3f}{240 / median:>14.0f}"
    )
    print(f"{'fishlab numba RK4 (best)':<38}{best:>14.3f}{240 / best:>14.0f}")
    print(f"{'  with walls and servos (median)':<38}{median_full:>14.3f}{240 / median_full:>14.0f}")
    print(f"{'baseline: scipy DOP853 on plant_rhs':<38}{scipy_240:>14.2f}{240 / scipy_240:>14.1f}")
    worst = max(median, median_full)
    status = "meets" if 240 / worst >= TARGET else "MISSES"
    print(f"target >= {TARGET:.0f}x real time: {status} ({240 / worst:.0f}x, the slower of the two)")


if __name__ == "__main__":
    main()
