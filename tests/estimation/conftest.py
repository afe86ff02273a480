"""Fixtures the tests of estimation/ share."""

from __future__ import annotations

import pytest

from vvenv.estimation import load_estimator


@pytest.fixture(scope="module")
def episode(lane_change):
    """The recorded lane change of the pickup (conftest): (inputs, vehicle)."""
    return lane_change


@pytest.fixture(scope="module")
def artifact():
    return load_estimator("fnn")
