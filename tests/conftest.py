"""Shared fixtures."""

import pytest

from fishlab.params import RobotParams


@pytest.fixture(scope="session")
def robot() -> RobotParams:
    """Table I."""
    return RobotParams.paper()
