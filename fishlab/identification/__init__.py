"""Estimating what the paper measures: the pose observer and the identification of section IV-A.

* :mod:`~fishlab.identification.observer` — camera model and the (extended) high-gain observers
  that turn 30 Hz poses into velocities;
* :mod:`~fishlab.identification.identify` — the entry point
  (:func:`~fishlab.identification.identify.identify`) of the paper's identification of
  ``C_D, C_L, C_M, lambda`` (public as ``fishlab.identify``; it re-exports the public names of
  the pieces below);
* :mod:`~fishlab.identification.design` (the protocol, ``data/identification.toml``),
  :mod:`~fishlab.identification.sessions` (the protocol simulated and logged),
  :mod:`~fishlab.identification.segments` (a session cut into experiments),
  :mod:`~fishlab.identification.regression` (stage 1, least squares),
  :mod:`~fishlab.identification.output_error` (stage 2), :mod:`~fishlab.identification.bootstrap`
  (confidence intervals);
* :mod:`~fishlab.identification.cli` — ``python -m fishlab.identification``: identify a session
  log into a new robot file (an application: it may import :mod:`fishlab.viz`).

May import: the core (:mod:`fishlab.params`, :mod:`fishlab.fins`, :mod:`fishlab.model`,
:mod:`fishlab.calibration`, :mod:`fishlab.config`, :mod:`fishlab.angles`,
:mod:`fishlab.sessionlog`); the command line also the layers below the applications. Figures
of the identification live in :mod:`fishlab.viz`.
"""
