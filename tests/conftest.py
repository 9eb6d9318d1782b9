"""Shared fixtures."""

import pytest

from fishlab.metrics import MetricWindowWarning
from fishlab.params import RobotParams


@pytest.fixture(scope="session")
def robot() -> RobotParams:
    """Table I."""
    return RobotParams.paper()


def pytest_collection_modifyitems(items):
    """The unit tests run short trials for speed (seconds, not the paper's 240 s): their
    steady-state and late-window metrics are NaN with a MetricWindowWarning each time, which
    would fail every such test (and every trial of a fixture) under ``-W error``. A mark on each
    test ignores it, fixtures included (marks take precedence over ``-W``); tests/test_choice.py
    checks that it is given (``pytest.warns`` records it regardless)."""
    name = f"{MetricWindowWarning.__module__}.{MetricWindowWarning.__name__}"
    mark = pytest.mark.filterwarnings(f"ignore::{name}")
    for item in items:
        item.add_marker(mark)
