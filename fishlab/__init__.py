"""fishlab: trajectory tracking control of a rowing pectoral fin-actuated robotic fish.

Modules by role: :mod:`fishlab.params` (Table I, fin beats), :mod:`fishlab.fins` (eq. 9, 11-13),
:mod:`fishlab.model` (plant eq. 7, averaged model eq. 10), :mod:`fishlab.plotting` (one look for
every figure), :mod:`fishlab.cli` (``fishlab reproduce``).
"""

import os

__all__ = ["__version__", "fast_mode"]
__version__ = "0.1.0"


def fast_mode() -> bool:
    """True when ``FISHLAB_FAST=1``: notebooks shorten horizons (used under nbval)."""
    return os.environ.get("FISHLAB_FAST", "0") not in ("", "0", "false", "False")
