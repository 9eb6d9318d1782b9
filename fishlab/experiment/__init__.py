"""The simulated experiments: closed-loop trials, the paper's claims, studies beyond the paper.

* :mod:`~fishlab.experiment.simulation` — one closed-loop trial (plant, camera, observer,
  controller) and the five-trial experiment of section IV-B (public as :mod:`fishlab.sim`);
* :mod:`~fishlab.experiment.claims` — the paper's claims evaluated on experiments;
* :mod:`~fishlab.experiment.yaw` — notebook 08's yaw-authority study;
* :mod:`~fishlab.experiment.sweep` — many trials on dask.distributed, cached and resumable
  (public as :mod:`fishlab.sweep`);
* :mod:`~fishlab.experiment.robustness` — notebook 06's robustness studies on the sweep, with the
  spread over seeds;
* :mod:`~fishlab.experiment.claims_map` — notebook 09's map of where each claim holds (beyond the
  paper).

The settings they read are :mod:`fishlab.settings` (``data/experiment.toml``).

May import: the core and every pipeline (:mod:`fishlab.scaling`, :mod:`fishlab.identification`,
:mod:`fishlab.control`, :mod:`fishlab.hardware`). Never :mod:`fishlab.viz`.
"""

import importlib
from typing import TYPE_CHECKING

# the settings' former home: ``from fishlab.experiment import experiment_config`` keeps working
from fishlab.settings import ExperimentConfig, experiment_config  # noqa: F401

#: The public names of the experiments, each at its home module (loaded on first use).
_HOMES = {
    "run_trial": "fishlab.experiment.simulation",
    "paper_experiment": "fishlab.experiment.simulation",
    "compare": "fishlab.experiment.simulation",
    "Trial": "fishlab.experiment.simulation",
    "Experiment": "fishlab.experiment.simulation",
    "TrialSpec": "fishlab.experiment.sweep",
    "run_sweep": "fishlab.experiment.sweep",
}
__all__ = ["ExperimentConfig", "run_trial", "paper_experiment", "compare", "Trial", "Experiment", "TrialSpec",
           "run_sweep"]  # fmt: skip

if TYPE_CHECKING:  # what type checkers and documentation tools see
    from fishlab.experiment.simulation import Experiment, Trial, compare, paper_experiment, run_trial
    from fishlab.experiment.sweep import TrialSpec, run_sweep


def __getattr__(name: str):
    if name in _HOMES:
        return getattr(importlib.import_module(_HOMES[name]), name)
    raise AttributeError(f"module 'fishlab.experiment' has no attribute {name!r}")


def __dir__():
    return sorted(list(globals()) + __all__)
