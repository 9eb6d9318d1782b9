"""One closed-loop trial's wall time, side by side with the code before the speed work.

    python benchmarks/trial.py [--repeat 5] [--controller backstepping pid] [--baseline REV | --no-baseline]

**Side by side.** The baseline is this repository at ``--baseline`` (default
:data:`BASELINE_REV`: main just before the allocation kernels and the loop's glue were made
faster; it runs today's loop, the least-amplitude tie-break and the validated two-fin scaling,
and gives the same trials). Its ``fishlab/`` and ``data/`` are extracted with ``git archive``
into ``results/benchmarks/baseline-<rev>/`` (git-ignored; its numba caches stay there, so only
the first run compiles them, ~1 min). Two child processes (``benchmarks/_trial_child.py``), one
importing the baseline and one this checkout, run the paper's 240 s trial on the fin-resolved
plant (fast allocation, camera model and observer in the loop) for seeds ``0 .. repeat-1``,
*interleaved* (baseline seed 0, current seed 0, baseline seed 1, ...), so a machine that slows
down or speeds up during the run affects both alike. Printed: the median wall time of each, the
speed-up and the 3x target for the backstepping trial (the unit of every sweep), and whether
the trials agree: every ``Trial`` array (states, measurements, estimates, commands, beats)
bitwise, else the largest difference relative to the array's largest magnitude against the
1e-9 bound, and the metrics likewise.

**Where the time goes** (this checkout, in this process): the plant alone, the observer updates
and the controller steps (the sum of its step times), for one trial per controller, beside the
2 s per trial target.

The 3x target was set when a backstepping trial took 0.78 s on the loop of that time (no
tie-break, the scaling interpolated and defect-corrected); the loop does more work since, which
is why the speed-up is measured against the baseline checkout running today's loop, not
against that figure (printed for reference). Timings on the shared 2-core machine vary by
tens of percent from minute to minute; the load average (``os.getloadavg``) is printed before
and after.

BLAS threads: the controllers' small matrix functions (e.g. ``scipy.linalg.expm`` of the 6x6
auxiliary system) run ~100x slower with multithreaded OpenBLAS on a loaded 2-core machine, so
this script and its children pin ``OPENBLAS_NUM_THREADS=1`` (and OMP) unless they are set.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import io  # noqa: E402
import json  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tarfile  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from fishlab.experiment.simulation import run_trial  # noqa: E402
from fishlab.identification.observer import CameraModel, PoseObserver  # noqa: E402
from fishlab.model import BeatPair, simulate_plant  # noqa: E402
from fishlab.params import RobotParams  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
CHILD = Path(__file__).resolve().with_name("_trial_child.py")

#: main just before the speed work (the parent of the merge of the faster kernels): the same loop
#: and, checked here on every run, the same trials.
BASELINE_REV = "afd6308519130c1842c234f43180d2cae5162674"
TARGET_S = 2.0  # s per 240 s trial
SPEEDUP_TARGET = 3.0  # backstepping trial, against the baseline
RTOL = 1e-9  # results unchanged to this, relative to each array's largest magnitude
#: the backstepping trial (s) when the 3x target was set, on the loop of that time
TARGET_SET_AT_S = 0.78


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
    return {"plant": plant, "observer": observer, "controller": float(np.sum(trial.solve_times))}


def _baseline_dir(rev: str) -> Path | None:
    """The baseline's ``fishlab/`` and ``data/`` (extracted once), or None without git history."""
    try:
        full = subprocess.run(["git", "-C", str(REPO), "rev-parse", "--verify", f"{rev}^{{commit}}"],
                              capture_output=True, text=True, check=True).stdout.strip()  # fmt: skip
    except (OSError, subprocess.CalledProcessError) as exc:
        print(f"baseline {rev}: not in this checkout's git history ({exc}); side by side skipped")
        return None
    folder = REPO / "results" / "benchmarks" / f"baseline-{full[:12]}"
    if not (folder / ".complete").is_file():
        archive = subprocess.run(["git", "-C", str(REPO), "archive", "--format=tar", full, "fishlab", "data"],
                                 capture_output=True, check=True).stdout  # fmt: skip
        folder.mkdir(parents=True, exist_ok=True)
        with tarfile.open(fileobj=io.BytesIO(archive)) as tar:
            tar.extractall(folder, filter="data")
        (folder / ".complete").write_text(full + "\n")
    return folder


class _Child:
    """A ``_trial_child.py`` process importing the fishlab under ``root``."""

    def __init__(self, root: Path, label: str):
        env = dict(os.environ, PYTHONPATH=str(root))
        self.label = label
        self.proc = subprocess.Popen([sys.executable, str(CHILD)], cwd=root, env=env, text=True,
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE)  # fmt: skip
        hello = json.loads(self._line())
        if not Path(hello["fishlab"]).resolve().is_relative_to(root.resolve()):
            raise RuntimeError(f"{label}: the child imported {hello['fishlab']}, not the one under {root}")

    def _line(self) -> str:
        line = self.proc.stdout.readline()
        if not line:
            raise RuntimeError(f"{self.label}: the child process ended (exit code {self.proc.wait()})")
        return line

    def run(self, controller: str, seed: int, out: Path) -> dict:
        self.proc.stdin.write(json.dumps({"controller": controller, "seed": seed, "out": str(out)}) + "\n")
        self.proc.stdin.flush()
        return json.loads(self._line())

    def close(self) -> None:
        self.proc.stdin.close()
        self.proc.wait()


def _compare(a: Path, b: Path) -> tuple[bool, float]:
    """(every array bitwise equal, the largest difference relative to the array's largest |value|)."""
    with np.load(a) as x, np.load(b) as y:
        bitwise, worst = True, 0.0
        for key in y.files:
            u, v = x[key], y[key]
            if u.shape != v.shape:
                return False, float("inf")
            bitwise = bitwise and np.array_equal(u, v, equal_nan=True)
            scale = float(np.nanmax(np.abs(v))) if v.size else 0.0
            diff = float(np.nanmax(np.abs(u - v))) if v.size else 0.0
            if np.any(np.isnan(u) != np.isnan(v)):
                diff = float("inf")
            worst = max(worst, diff / scale if scale > 0 else diff)
    return bitwise, worst


def _side_by_side(baseline: Path, controllers, repeat: int) -> None:
    print(f"side by side: baseline {baseline.name} against this checkout, 240 s trials, "
          f"seeds 0..{repeat - 1} interleaved (first run: the baseline compiles its numba kernels, "
          "~1 min)", flush=True)  # fmt: skip
    children = {"baseline": _Child(baseline, "baseline"), "current": _Child(REPO, "current")}
    print(f"{'controller':<14}{'baseline (s)':>13}{'current (s)':>12}{'speed-up':>10}{'target':>8}"
          f"{'3x goal (s)':>12}  {'trials':<40}")  # fmt: skip
    try:
        with tempfile.TemporaryDirectory() as tmp:
            for name in controllers:
                walls = {k: [] for k in children}
                equal, worst, metric_worst = True, 0.0, 0.0
                for seed in range(repeat):
                    out, metrics = {}, {}
                    for label, child in children.items():
                        out[label] = Path(tmp) / f"{label}-{name}-{seed}.npz"
                        res = child.run(name, seed, out[label])
                        walls[label].append(res["wall"])
                        metrics[label] = res["metrics"]
                    same, rel = _compare(out["current"], out["baseline"])
                    equal, worst = equal and same, max(worst, rel)
                    for k, v in metrics["baseline"].items():
                        u = metrics["current"][k]
                        if not (u == v or (np.isnan(u) and np.isnan(v))):
                            metric_worst = max(metric_worst, abs(u - v) / max(abs(v), 1e-300))
                base, cur = float(np.median(walls["baseline"])), float(np.median(walls["current"]))
                speedup = base / cur
                if name == "backstepping":
                    goal = base / SPEEDUP_TARGET
                    verdict = f"{SPEEDUP_TARGET:>7.1f}x{goal:>12.2f}  {'meets' if cur <= goal else 'SHORT'}"
                else:
                    verdict = f"{'-':>8}{'-':>12}      "
                if equal:
                    agree = "bitwise equal"
                else:
                    ok = worst <= RTOL and metric_worst <= RTOL
                    agree = (f"{'within' if ok else 'DIFFER beyond'} {RTOL:g}: arrays {worst:.1e}, "
                             f"metrics {metric_worst:.1e}")  # fmt: skip
                print(f"{name:<14}{base:>13.3f}{cur:>12.3f}{speedup:>9.2f}x{verdict}  {agree}", flush=True)
    finally:
        for child in children.values():
            child.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5, help="trials (seeds 0..repeat-1) per controller")
    parser.add_argument("--controller", nargs="*", default=["backstepping", "pid"])
    parser.add_argument("--baseline", default=BASELINE_REV, help="git revision of the baseline")
    parser.add_argument("--no-baseline", action="store_true", help="skip the side-by-side run")
    args = parser.parse_args()
    load_before = os.getloadavg()
    if not args.no_baseline:
        baseline = _baseline_dir(args.baseline)
        if baseline is not None:
            _side_by_side(baseline, args.controller, args.repeat)
            print(f"(when the 3x target was set a backstepping trial took {TARGET_SET_AT_S} s on the loop of "
                  "that time, which did less work: no tie-break, interpolated scaling)")  # fmt: skip
    print(f"\nthis checkout, one trial each: {'controller':<14}{'trial (s)':>10}{'target (s)':>11}"
          f"{'plant':>8}{'observer':>10}{'control':>9}{'step med (ms)':>15}")  # fmt: skip
    for name in args.controller:
        run_trial(name, duration=5.0)  # warm-up
        trial = run_trial(name, seed=0)
        parts = _parts(trial)
        flag = "ok" if trial.wall_time <= TARGET_S else "SLOWER"
        print(f"{'':<30}{name:<14}{trial.wall_time:>10.2f}{TARGET_S:>11.1f}{parts['plant']:>8.2f}"
              f"{parts['observer']:>10.3f}{parts['controller']:>9.2f}"
              f"{1e3 * np.median(trial.solve_times):>15.2f}  {flag}")  # fmt: skip
    load_after = os.getloadavg()
    print("parts are seconds per trial: 'plant' the fin-resolved plant alone (fins still), 'observer' "
          "PoseObserver.update_many once per control period (as run_trial), 'control' the sum of the "
          "controller's step times; load average (1, 5, 15 min) before "
          f"{tuple(round(x, 2) for x in load_before)}, after {tuple(round(x, 2) for x in load_after)}; "
          f"OPENBLAS_NUM_THREADS={os.environ['OPENBLAS_NUM_THREADS']}")


if __name__ == "__main__":
    main()
