"""Child process of ``benchmarks/trial.py``: runs trials of whichever fishlab it imports.

Started with ``PYTHONPATH`` pointing at a checkout (the current one or the baseline's). It warms up
(imports, numba caches: a first run of a checkout compiles them), prints one JSON line
``{"fishlab": <package path>}``, then for every request line ``{"controller", "seed", "out"}`` on
stdin runs that 240 s paper trial, saves its arrays to ``out`` (``.npz``) and prints
``{"wall": s, "control": s, "step_median": s, "metrics": {...}}``. Uses only names that exist in
both checkouts (``fishlab.experiment.simulation.run_trial`` and the ``Trial`` arrays).
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import json  # noqa: E402
import sys  # noqa: E402

import numpy as np  # noqa: E402

import fishlab  # noqa: E402
from fishlab.experiment.simulation import run_trial  # noqa: E402

#: The Trial arrays compared between the two checkouts (everything but the timings).
ARRAYS = ("initial_state", "t", "state", "measured", "estimate", "control_t", "commands", "beat_start",
          "beat_period", "beat_commands")  # fmt: skip


def main() -> None:
    for name in ("backstepping", "pid"):
        run_trial(name, duration=5.0)
    print(json.dumps({"fishlab": fishlab.__file__}), flush=True)
    for line in sys.stdin:
        request = json.loads(line)
        trial = run_trial(request["controller"], seed=int(request["seed"]))
        np.savez(request["out"], **{k: np.asarray(getattr(trial, k)) for k in ARRAYS})
        metrics = {k: float(v) for k, v in trial.metrics().items() if k != "solve_time_s"}
        print(json.dumps({"wall": trial.wall_time, "control": float(np.sum(trial.solve_times)),
                          "step_median": float(np.median(trial.solve_times)), "metrics": metrics}),
              flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
