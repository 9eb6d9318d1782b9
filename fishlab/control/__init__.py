"""Controllers: the dual-loop backstepping controller and the PID baseline (section III, IV-B).

Both implement :class:`fishlab.control.common.Controller`:
``step(t, measured_state, reference) -> FinCommand``.
"""

from fishlab.control.allocation import Allocation, allocate
from fishlab.control.backstepping import Backstepping, BacksteppingGains
from fishlab.control.common import Controller, FinCommand
from fishlab.control.pid import PID, PIDGains

__all__ = [
    "Allocation", "allocate",
    "Backstepping", "BacksteppingGains", "Controller", "FinCommand", "PID", "PIDGains",
]  # fmt: skip
