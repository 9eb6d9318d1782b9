"""Sweep throughput: trials per second in this process ("serial") and on a 2-worker dask cluster.

    python benchmarks/sweep.py [--trials 32] [--duration 120] [--tiny 40] [--workers 2]

Both runs use :func:`fishlab.sweep.run_sweep` without a cache on the same specs (half
backstepping, half PID, distinct seeds, the paper's reference cut at ``--duration`` s); the
cluster is :func:`fishlab.sweep.local_cluster`, the one ``run_sweep(scheduler=None)`` starts.
Start-up is excluded: the cluster is started and every worker runs a warm-up trial (imports, numba
caches) before the clock starts, and the serial run is preceded by a warm-up trial too. Target: a
speed-up of at least 1.7 on 2 cores for 120 s trials. Then ``--tiny`` trials of 1 s show the
per-task overhead of the cluster: ``(workers x cluster time - serial time) / trials``, i.e. what
dask adds to each task (scheduling, transfer of the spec and the row) beyond the trial itself.

The machine is shared: the load average is printed before and after (``os.getloadavg``); a
figure taken at a load above ~1 on 2 cores understates the speed-up. The serial run pins one
BLAS thread (``OPENBLAS_NUM_THREADS=1`` unless set), as dask's nanny does for its workers.
"""

from __future__ import annotations

import os

# one BLAS thread in this process too, as dask's nanny gives its workers (benchmarks/trial.py
# explains why: small matrix functions are much slower multithreaded on a loaded 2-core machine)
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import time  # noqa: E402

from fishlab.sweep import TrialSpec, local_cluster, run_sweep  # noqa: E402

TARGET_SPEEDUP = 1.7


def _warm() -> None:
    TrialSpec("backstepping", 0, duration=3.0).run()
    TrialSpec("pid", 0, duration=3.0).run()


def _noop(x):
    return x


def _load() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def _timed(specs, scheduler) -> tuple[float, float, float]:
    """(wall time of the sweep, summed wall time inside the tasks, CPU time of this process) in s."""
    start, cpu = time.perf_counter(), time.process_time()
    rows = run_sweep(specs, scheduler=scheduler, cache=False, progress=False)
    elapsed, cpu = time.perf_counter() - start, time.process_time() - cpu
    failed = [r["error"] for r in rows if r["error"]]
    if failed:
        raise RuntimeError(f"{len(failed)} trials failed: {failed[0]}")
    return elapsed, sum(r["wall_time_s"] for r in rows), cpu


def main() -> None:
    from distributed import Client

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=32, help="trials per run (half of each controller)")
    parser.add_argument("--duration", type=float, default=120.0, help="s of simulated time per trial")
    parser.add_argument("--tiny", type=int, default=40, help="1 s trials for the per-task overhead")
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    controllers = ("backstepping", "pid")
    specs = [TrialSpec(controllers[i % 2], 100 + i, duration=args.duration) for i in range(args.trials)]
    tiny = [TrialSpec("pid", 1000 + i, duration=1.0) for i in range(args.tiny)]
    print(f"load average before: {_load()} (1, 5, 15 min; {os.cpu_count()} cores)")

    _warm()
    serial, serial_in, _ = _timed(specs, "serial")
    serial_tiny, _, _ = _timed(tiny, "serial")
    with local_cluster(args.workers, host="127.0.0.1") as cluster, Client(cluster) as client:
        client.run(_warm)  # every worker: imports and numba caches loaded before the clock starts
        parallel, parallel_in, client_cpu = _timed(specs, client)
        parallel_tiny, _, _ = _timed(tiny, client)
        start = time.perf_counter()  # dask's own floor: as many no-op tasks, results gathered
        client.gather(client.map(_noop, range(args.tiny), pure=False))
        noop = (time.perf_counter() - start) / args.tiny

    speedup = serial / parallel
    flag = "ok" if speedup >= TARGET_SPEEDUP else "BELOW TARGET"
    print(f"{'run':<34}{'serial':>10}{f'{args.workers} workers':>12}{'speed-up':>10}{'target':>8}")
    print(f"{f'{args.trials} x {args.duration:g} s trials (trials/s)':<34}{args.trials / serial:>10.2f}"
          f"{args.trials / parallel:>12.2f}{speedup:>10.2f}{TARGET_SPEEDUP:>8.1f}  {flag}")  # fmt: skip
    print(f"{f'{args.tiny} x 1 s trials (trials/s)':<34}{args.tiny / serial_tiny:>10.1f}"
          f"{args.tiny / parallel_tiny:>12.1f}{serial_tiny / parallel_tiny:>10.2f}")  # fmt: skip
    busy = parallel_in / (args.workers * parallel)
    print(f"one {args.duration:g} s trial, wall time in the task: {serial_in / args.trials:.3f} s serial, "
          f"{parallel_in / args.trials:.3f} s on a worker (workers busy {busy:.0%} of the sweep; "
          f"the client and scheduler used {client_cpu:.2f} s CPU)")  # fmt: skip
    overhead = (args.workers * parallel_tiny - serial_tiny) / args.tiny
    print(f"per-task overhead of the cluster: {1e3 * overhead:.1f} ms "
          f"(a 1 s trial alone: {1e3 * serial_tiny / args.tiny:.1f} ms; a no-op dask task: "
          f"{1e3 * noop:.1f} ms of wall time on the cluster)")  # fmt: skip
    print(f"load average after: {_load()}")


if __name__ == "__main__":
    main()
