"""Controllers: the dual-loop backstepping controller and the PID baseline (section III, IV-B).

Both implement :class:`fishlab.control.common.Controller`:
``step(t, measured_state, reference) -> FinCommand``.

* :mod:`~fishlab.control.backstepping` — the outer loop, eq. (14)-(38);
* :mod:`~fishlab.control.allocation` — the inner loop, the allocation (39);
* :mod:`~fishlab.control.pid`, :mod:`~fishlab.control.pid_analysis` — the PID of section IV-B
  and its python-control analysis;
* :mod:`~fishlab.control.loop` — :class:`~fishlab.control.loop.LoopPolicy`, the loop's decisions
  (feedback view, heading branch, when a step is due, when a command takes effect) that the
  simulation and the live session share;
* :mod:`~fishlab.control.protocol` — the identification protocol of section IV-A as an
  open-loop controller, to record identification logs in a live session.

May import: the core, :mod:`fishlab.scaling` and :mod:`fishlab.identification` (the protocol's
design).
"""

from fishlab.control.allocation import Allocation, allocate
from fishlab.control.backstepping import Backstepping, BacksteppingGains
from fishlab.control.common import Controller, FinCommand
from fishlab.control.loop import LoopPolicy
from fishlab.control.pid import PID, PIDGains

__all__ = [
    "Allocation", "allocate",
    "Backstepping", "BacksteppingGains", "Controller", "FinCommand", "LoopPolicy", "PID", "PIDGains",
]  # fmt: skip
