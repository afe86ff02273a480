"""Shared fixtures: a VehicleSim factory that closes every sim it made; one recorded lane change of the pickup."""

import pytest

from recorders import read_episode, record_test
from vvenv.estimation.features import INPUT_SIGNALS
from vvenv.scenarios.campaigns import TestSpec
from vvenv.simulator.sim import VehicleSim


@pytest.fixture
def make_sim():
    """``make_sim(*args, **kwargs)`` builds a VehicleSim; all of them are closed at teardown."""
    sims = []

    def make(*args, **kwargs):
        sim = VehicleSim(*args, **kwargs)
        sims.append(sim)
        return sim

    yield make
    for sim in sims:
        sim.close()


@pytest.fixture(scope="session")
def lane_change_recording(tmp_path_factory):
    """A recorded ISO double lane change of the pickup (58 km/h, dry, default noisy sensors): its .mcap."""
    out = tmp_path_factory.mktemp("lane_change")
    spec = TestSpec(
        test_id="x",
        row="x",
        env_id="vvenv/DoubleLaneChange-v0",
        vehicle="pickup_truck",
        surface="dry",
        grade=0.0,
        speed_kph=58,
        seed=1,
    )
    return out / record_test(spec, out)["file"]


@pytest.fixture(scope="session")
def lane_change(lane_change_recording):
    """(inputs (n, 8) in INPUT_SIGNALS order, vehicle parameters) of the recorded lane change."""
    e = read_episode(lane_change_recording)
    return e.select(list(INPUT_SIGNALS)), e.vehicle
