"""Shared fixtures."""

import warnings

import pytest

from fishlab.metrics import MetricWindowWarning
from fishlab.params import RobotParams


@pytest.fixture(scope="session")
def robot() -> RobotParams:
    """Table I."""
    return RobotParams.paper()


@pytest.fixture(autouse=True)
def _short_trials_have_no_steady_state():
    """The unit tests run short trials for speed (seconds, not the paper's 240 s): their
    steady-state and late-window metrics are NaN with a MetricWindowWarning each time, which
    would fail every such test under ``-W error``. It is ignored here; tests/test_sim.py checks
    that it is given (``pytest.warns`` records it regardless)."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", category=MetricWindowWarning)
        yield
