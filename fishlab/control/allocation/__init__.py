"""Inner loop of the dual-loop controller: fin-parameter allocation, eq. (39).

Given the nominal inputs ``v = (v1, v2, v3)`` of the backstepping outer loop (m/s^2, m/s^2,
rad/s^2), find the right and left amplitudes ``gamma_AR, gamma_AL`` and the common
power-to-recovery ratio ``zeta_f = zeta_R = zeta_L`` minimising (39),

    J = Q_x (u1 - v1)^2 + Q_y (u2 - v2)^2 + Q_w (u3 - v3)^2,

where ``u = (u1, u2, u3)`` are the effective fin inputs of eq. (19)-(21): the averaged forces
(11)-(13) of both fins (left fin mirrored) times the scaling functions ``K``, exactly as
:func:`fishlab.model.fin_inputs` computes them. Bounds (section IV-B): ``0 <= gamma_A <=
gamma_A,max``, ``zeta_min <= zeta_f <= zeta_max``; ``gamma_0`` and ``T_p`` are fixed. Weights,
solver settings and grid sizes come from ``data/allocation.toml`` (Q_w is printed "Q_z" in the
paper, an erratum).

What the modules hold:

* :mod:`.settings` — :class:`AllocationSettings` (``data/allocation.toml``);
* :mod:`.problem` — :class:`Allocation` (every solver's result), the problem context (bounds,
  eq. 11-13 times K), :func:`allocation_cost`, :func:`attainable_set`, :func:`random_targets`;
* :mod:`.kernels` — the numba kernels (cost, Jacobian, damped Newton, 1-D searches in zeta)
  on a packed :class:`~.kernels.Model` and :class:`~.kernels.Work`;
* :mod:`.fast` — the fast solver (``solver="fast"``, the default) and its tables;
* :mod:`.baselines` — the paper's GA (pymoo, ``"ga"``) and SciPy's DE (``"scipy"``);
* :mod:`.yardsticks` — :func:`exhaustive_reference`, the slow yardstick of the tests and
  ``benchmarks/allocation.py``;
* :mod:`.bias` — BEYOND THE PAPER: the biases ``gamma_0R, gamma_0L`` as decision variables too
  (``allocate(..., bias="free")``), which makes the sway input commandable;
* :mod:`.api` — :func:`allocate`, the entry point.

May import: the core (:mod:`fishlab.params`, :mod:`fishlab.fins`, :mod:`fishlab.model`) and
:mod:`fishlab.scaling`; within :mod:`fishlab.control`, only :mod:`fishlab.control.common`.
"""

from fishlab.control.allocation.api import BIAS_MODES, SOLVERS, allocate
from fishlab.control.allocation.problem import Allocation, allocation_cost, attainable_set, random_targets
from fishlab.control.allocation.settings import MAX_TIE_REL_TOL, AllocationSettings
from fishlab.control.allocation.yardsticks import exhaustive_reference

__all__ = [
    "Allocation",
    "AllocationSettings",
    "MAX_TIE_REL_TOL",
    "allocate",
    "exhaustive_reference",
    "attainable_set",
    "allocation_cost",
    "random_targets",
    "SOLVERS",
    "BIAS_MODES",
]
