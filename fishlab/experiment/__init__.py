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

# the settings' former home: ``from fishlab.experiment import experiment_config`` keeps working
from fishlab.settings import ExperimentConfig, experiment_config  # noqa: F401
