"""Shared fixtures: one small simulator on the built-in test route (3 x 3 tiles per scene to stay fast)."""

from __future__ import annotations

import pytest

from sgm_odometry.simulation import LidarSimulator, SimSettings, make_route

FAST = SimSettings(neighbourhood_tiles=1)


@pytest.fixture(scope="session")
def test_sim() -> LidarSimulator:
    return LidarSimulator(make_route("test", frames=6), seed=3, settings=FAST)
