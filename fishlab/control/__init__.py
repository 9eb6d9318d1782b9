"""Controllers: the dual-loop backstepping controller and the PID baseline (section III, IV-B).

Both implement :class:`fishlab.control.common.Controller`:
``step(t, measured_state, reference) -> FinCommand``.
"""

from fishlab.control.common import Controller, FinCommand

__all__ = ["Controller", "FinCommand"]
