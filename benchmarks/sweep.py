"""Sweep throughput: serial, two plain processes, and a 2-worker dask cluster, side by side.

    python benchmarks/sweep.py [--trials 64] [--duration 120] [--rounds 3] [--tiny 40] [--workers 2]

Every round times the same specs (half backstepping, half PID, distinct seeds, the paper's
reference cut at ``--duration`` s) three ways, one after the other:

* **serial**: :func:`fishlab.sweep.run_sweep` with ``scheduler="serial"`` in this process;
* **plain processes**: the specs split in ``--workers`` parts of the same mix (every n-th pair of
  a backstepping and a PID trial), each run serially by its own plain Python process, all
  started at once (each warmed up first). No dask, a static split: what the machine's cores
  deliver to independent trials without a scheduler;
* **dask**: ``run_sweep`` on :func:`fishlab.sweep.local_cluster` (the cluster
  ``run_sweep(scheduler=None)`` starts), started and warmed up (imports, numba caches) before the
  clock starts and closed after the round: the serial and plain runs have no cluster beside them
  (an idle cluster's event loops in this process slowed the serial run by 20-35 %).

No cache in any of them. Printed per round: trials per second and the speed-ups over serial,
and the dask run's share of the plain processes' throughput; then the medians over the rounds.
Target: a dask speed-up of at least 1.7 on 2 cores for 120 s trials, start-up excluded. Then
``--tiny`` trials of 1 s show the per-task overhead of the cluster: ``(workers x cluster time -
serial time) / trials``, i.e. what dask adds to each task beyond the trial itself, beside a no-op
task.

The machine is shared and its speed drifts by tens of percent from minute to minute; the rounds
interleave the three ways so that the drift touches them alike, and the load average
(``os.getloadavg``) is printed before and after. Everything pins one BLAS thread
(``OPENBLAS_NUM_THREADS=1`` unless set), as dask's nanny does for its workers.
"""

from __future__ import annotations

import os

# one BLAS thread in this process too, as dask's nanny gives its workers (benchmarks/trial.py
# explains why: small matrix functions are much slower multithreaded on a loaded 2-core machine)
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import statistics  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

from fishlab.sweep import TrialSpec, local_cluster, run_sweep  # noqa: E402

TARGET_SPEEDUP = 1.7
#: The environment the plain processes get: this one as it started (a dask nanny sets
#: ``MALLOC_TRIM_THRESHOLD_`` and others in its own process, here, for the workers it spawns).
_ENV0 = dict(os.environ)

#: A plain process of the "plain processes" run: warms up, says "ready", waits for "go", runs its
#: specs serially (JSON list on the first stdin line) and prints its wall time.
_CHILD = """
import json, os, sys, time
from fishlab.sweep import TrialSpec, run_sweep
specs = [TrialSpec.from_dict(d) for d in json.loads(sys.stdin.readline())]
TrialSpec("backstepping", 0, duration=3.0).run(); TrialSpec("pid", 0, duration=3.0).run()
print("ready", flush=True)
sys.stdin.readline()
start = time.perf_counter()
rows = run_sweep(specs, scheduler="serial", cache=False, progress=False)
assert not any(r["error"] for r in rows), [r["error"] for r in rows if r["error"]][:1]
print(json.dumps({"elapsed": time.perf_counter() - start}), flush=True)
"""


def _warm() -> None:
    TrialSpec("backstepping", 0, duration=3.0).run()
    TrialSpec("pid", 0, duration=3.0).run()


def _noop(x):
    return x


def _load() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def _timed(specs, scheduler) -> tuple[float, float]:
    """(wall time of the sweep, summed wall time inside the tasks) in s."""
    start = time.perf_counter()
    rows = run_sweep(specs, scheduler=scheduler, cache=False, progress=False)
    elapsed = time.perf_counter() - start
    failed = [r["error"] for r in rows if r["error"]]
    if failed:
        raise RuntimeError(f"{len(failed)} trials failed: {failed[0]}")
    return elapsed, sum(r["wall_time_s"] for r in rows)


def _plain_processes(specs, n: int) -> float:
    """Wall time of ``n`` plain processes running interleaved parts of ``specs`` at once."""
    procs = [subprocess.Popen([sys.executable, "-c", _CHILD], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                              text=True, env=_ENV0) for _ in range(n)]  # fmt: skip
    try:
        for k, proc in enumerate(procs):
            # the specs alternate between the two controllers: every n-th pair, so that each
            # process gets the same mix (a backstepping trial costs ~3 PID trials)
            mine = [s.to_dict() for j, s in enumerate(specs) if (j // 2) % n == k]
            proc.stdin.write(json.dumps(mine) + "\n")
            proc.stdin.flush()
        for proc in procs:
            if proc.stdout.readline().strip() != "ready":
                raise RuntimeError(f"a plain process ended before it was ready (exit code {proc.wait()})")
        start = time.perf_counter()
        for proc in procs:
            proc.stdin.write("go\n")
            proc.stdin.flush()
        for proc in procs:
            line = proc.stdout.readline()
            if not line:
                raise RuntimeError(f"a plain process failed (exit code {proc.wait()})")
        return time.perf_counter() - start
    finally:
        for proc in procs:
            proc.stdin.close()
            proc.wait()


def main() -> None:
    from distributed import Client

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=64, help="trials per run (half of each controller)")
    parser.add_argument("--duration", type=float, default=120.0, help="s of simulated time per trial")
    parser.add_argument("--rounds", type=int, default=3, help="rounds of serial / plain processes / dask")
    parser.add_argument("--tiny", type=int, default=40, help="1 s trials for the per-task overhead")
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    controllers = ("backstepping", "pid")
    specs = [TrialSpec(controllers[i % 2], 100 + i, duration=args.duration) for i in range(args.trials)]
    tiny = [TrialSpec("pid", 1000 + i, duration=1.0) for i in range(args.tiny)]
    print(f"load average before: {_load()} (1, 5, 15 min; {os.cpu_count()} cores)")
    n = args.workers
    print(f"{args.trials} x {args.duration:g} s trials: trials per second and speed-up over serial")
    print(f"{'round':<7}{'serial':>8}{f'{n} plain':>10}{'speed-up':>10}{f'dask {n}w':>10}{'speed-up':>10}"
          f"{'of plain':>10}{'in task: serial':>17}{'on a worker':>13}{'target':>8}")  # fmt: skip
    _warm()
    results = []
    for k in range(args.rounds):
        # serial and plain processes with no cluster alive (its idle event loops would slow them)
        serial, serial_in = _timed(specs, "serial")
        plain = _plain_processes(specs, n)
        with local_cluster(n, host="127.0.0.1") as cluster, Client(cluster) as client:
            client.run(_warm)  # every worker: imports and numba caches loaded before the clock starts
            dask_t, dask_in = _timed(specs, client)
            if k == args.rounds - 1:
                parallel_tiny, _ = _timed(tiny, client)
                start = time.perf_counter()  # dask's own floor: as many no-op tasks, results gathered
                client.gather(client.map(_noop, range(args.tiny), pure=False))
                noop = (time.perf_counter() - start) / args.tiny
        results.append((serial, plain, dask_t))
        speedup = serial / dask_t
        flag = "ok" if speedup >= TARGET_SPEEDUP else "BELOW"
        m = args.trials
        print(f"{k + 1:<7}{m / serial:>8.2f}{m / plain:>10.2f}{serial / plain:>9.2f}x{m / dask_t:>10.2f}"
              f"{speedup:>9.2f}x{plain / dask_t:>10.0%}{serial_in / m:>15.3f} s{dask_in / m:>11.3f} s"
              f"{TARGET_SPEEDUP:>7.1f}  {flag}", flush=True)  # fmt: skip
    med = [statistics.median(r[i] for r in results) for i in range(3)]
    m = args.trials
    print(f"{'median':<7}{m / med[0]:>8.2f}{m / med[1]:>10.2f}{med[0] / med[1]:>9.2f}x{m / med[2]:>10.2f}"
          f"{med[0] / med[2]:>9.2f}x{med[1] / med[2]:>10.0%}")  # fmt: skip
    serial_tiny, _ = _timed(tiny, "serial")
    overhead = (n * parallel_tiny - serial_tiny) / args.tiny
    print(f"per-task overhead of the cluster ({args.tiny} x 1 s trials): {1e3 * overhead:.1f} ms "
          f"(a 1 s trial alone: {1e3 * serial_tiny / args.tiny:.1f} ms; a no-op dask task: "
          f"{1e3 * noop:.1f} ms of wall time on the cluster)")  # fmt: skip
    print("'in task': mean wall time of one trial inside run_sweep's task, serial and on a worker; "
          "'of plain': dask's throughput as a share of the plain processes'")
    print(f"load average after: {_load()}")


if __name__ == "__main__":
    main()
