"""Benchmark of the inner-loop allocation (39): fast vs the paper's GA vs SciPy's DE.

Usage::

    python benchmarks/allocation.py            # 200 targets (GA and DE on the first 40)
    python benchmarks/allocation.py --quick    # 40 targets (GA and DE on the first 10)

All solvers run in one process on the same seeded targets (fishlab.control.allocation.
random_targets: exactly producible, up to twice the attainable range, 100 times outside it,
and perturbed producible ones), interleaved target by target so that they share the machine's
load. The cost ratio is ``least cost found / reference cost`` (``Allocation.min_cost``, before
the amplitude tie-break of decision 8; the reference is the exhaustive reference of the same
module without the tie-break); costs below ``--floor`` (exactly producible targets) are raised
to the floor in both. Times are wall-clock seconds of whole ``allocate`` calls (fast and GA with
the tie-break, as the controller calls them); on a loaded machine they are pessimistic. The
last three lines: fast without the tie-break, with the identified scaling (``data/scaling.toml``)
on targets drawn with it, and the free-bias allocation (beyond the paper, ``bias="free"``).
"""

from __future__ import annotations

import os

# SciPy's L-BFGS-B (DE's final polish) calls multithreaded OpenBLAS, which is very slow for
# 3-variable problems on a loaded machine; one thread is the fair setting for every solver here.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import time

import numpy as np

from fishlab.control.allocation import (
    AllocationSettings,
    allocate,
    exhaustive_reference,
    random_targets,
)
from fishlab.params import RobotParams
from fishlab.scaling import default_scaling


def _row(name, times, ratios, n):
    t = np.asarray(times)
    r = np.asarray(ratios)
    return (
        f"| {name:<14} | {n:>4} | {np.median(t) * 1e3:>10.3f} | {np.percentile(t, 99) * 1e3:>10.3f} "
        f"| {np.median(r):>12.9f} | {np.max(r):>12.9f} |"
    )


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="short run (40 targets, 10 for GA/DE)")
    parser.add_argument("--targets", type=int, default=None, help="number of targets for fast")
    parser.add_argument("--slow-targets", type=int, default=None, help="targets for GA and DE")
    parser.add_argument("--seed", type=int, default=2026, help="seed of the targets")
    parser.add_argument("--floor", type=float, default=1e-9, help="cost floor of the ratio")
    args = parser.parse_args(argv)
    n_fast = args.targets or (40 if args.quick else 200)
    n_slow = min(args.slow_targets or (10 if args.quick else 40), n_fast)

    robot = RobotParams.paper()
    settings = AllocationSettings.default()
    scaling = default_scaling()
    targets = random_targets(robot, n_fast, seed=args.seed)
    targets_k = random_targets(robot, n_fast, seed=args.seed, scaling=scaling)
    # warm-up: numba compilation, pymoo import, table building
    for solver in ("fast", "ga", "scipy"):
        allocate(targets[0], robot, solver=solver)
    allocate(targets_k[0], robot, scaling=scaling)
    exhaustive_reference(targets[0], robot, tie_break=False)

    names = ("fast", "ga", "scipy", "reference", "fast, no tie", "fast, K ident.", "free bias")
    times = {name: [] for name in names}
    ratios = {name: [] for name in names}
    fast_slow_subset = []
    t_run = time.perf_counter()
    for n, v in enumerate(targets):
        ref = exhaustive_reference(v, robot, tie_break=False)
        times["reference"].append(ref.solve_time)
        ratios["reference"].append(1.0)
        floor_ref = max(ref.cost, args.floor)
        solvers = ("fast", "ga", "scipy") if n < n_slow else ("fast",)
        for solver in solvers:
            alloc = allocate(v, robot, solver=solver)
            times[solver].append(alloc.solve_time)
            ratios[solver].append(max(alloc.min_cost, args.floor) / floor_ref)
            if solver == "fast" and n < n_slow:
                fast_slow_subset.append(alloc.solve_time)
        plain = allocate(v, robot, tie_break=False)
        times["fast, no tie"].append(plain.solve_time)
        ratios["fast, no tie"].append(max(plain.cost, args.floor) / floor_ref)
        if n < n_slow:  # beyond the paper: the biases as decision variables too
            free = allocate(v, robot, bias="free")
            times["free bias"].append(free.solve_time)
            ratios["free bias"].append(max(free.min_cost, args.floor) / floor_ref)
        vk = targets_k[n]
        alloc = allocate(vk, robot, scaling=scaling)
        times["fast, K ident."].append(alloc.solve_time)
        if n < n_slow:
            ref_k = exhaustive_reference(vk, robot, scaling=scaling, tie_break=False)
            ratios["fast, K ident."].append(max(alloc.min_cost, args.floor) / max(ref_k.cost, args.floor))
    elapsed = time.perf_counter() - t_run

    s = settings
    print(f"# Allocation (39): {n_fast} targets (seed {args.seed}); GA and DE on the first {n_slow}")
    print(
        f"# GA: pymoo GA, population {s.ga_population_size}, {s.ga_generations} generations; "
        f"DE: scipy differential_evolution popsize {s.scipy_popsize}, maxiter {s.scipy_maxiter}; "
        f"fast: {s.fast_n_zeta} zeta x {s.fast_n_amplitude}^2 amplitude nodes "
        f"({s.fast_n_zeta_scaled} x {s.fast_n_amplitude_scaled}^2 with a scaling); tie-break band "
        f"(1 + {s.tie_rel_tol:g}) J_min + {s.tie_abs_tol:g} (fast and GA)"
    )
    load = os.getloadavg()[0]
    print(f"# load average at the end: {load:.2f} on {os.cpu_count()} cores; run {elapsed:.1f} s")
    print("| solver         |    n | median ms  |   p99 ms   | ratio median | ratio max    |")
    print("|----------------|------|------------|------------|--------------|--------------|")
    for name in names:
        print(_row(name, times[name], ratios[name], len(times[name])))
    med_fast = float(np.median(fast_slow_subset))
    print(
        f"speed-up fast vs ga (medians on the same {n_slow} targets): "
        f"{np.median(times['ga']) / med_fast:.0f}x; "
        f"fast vs scipy: {np.median(times['scipy']) / med_fast:.0f}x"
    )
    worse = sum(r > 1.0 + 1e-4 for r in ratios["fast"])
    print(f"fast worse than the reference by more than 1e-4 relative: {worse} of {n_fast} targets")
    print(f"(ratio of 'fast, K ident.' on the first {n_slow} targets, against the reference with that K;")
    print(f" 'free bias' (beyond the paper) on the first {n_slow}, against the fixed-bias reference:")
    print("  < 1 is a lower cost than the paper's problem allows)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
