"""vvenv: vehicle velocity estimation environments.

A full-size car on pybullet with raycast wheels and Magic Formula tires (``vvenv.sim``), its parameters
and catalog (``vvenv.vehicles``), road surfaces and tracks (``vvenv.surfaces``, ``vvenv.track``) and
100 Hz sensors (``vvenv.sensors``).
"""

from vvenv.errors import (
    InvalidCommandError,
    InvalidParameterError,
    ResetNeededError,
    SimulationDivergedError,
    UnknownNameError,
    VvenvError,
)
from vvenv.sensors import SensorConfig
from vvenv.sim import Command, Sample, SimConfig, Truth, VehicleSim
from vvenv.surfaces import SURFACES, Surface, get_surface
from vvenv.track import Patch, Track, flat_track, grade_track, split_mu_track
from vvenv.vehicles import CATALOG, Drivetrain, TireParams, VehicleParams, get_vehicle, sample_vehicle

__version__ = "0.1.0"

from vvenv.envs import register_envs  # noqa: E402

register_envs()

__all__ = [
    "CATALOG",
    "SURFACES",
    "Command",
    "Drivetrain",
    "InvalidCommandError",
    "InvalidParameterError",
    "Patch",
    "ResetNeededError",
    "Sample",
    "SensorConfig",
    "SimConfig",
    "SimulationDivergedError",
    "Surface",
    "TireParams",
    "Track",
    "Truth",
    "UnknownNameError",
    "VehicleParams",
    "VehicleSim",
    "VvenvError",
    "flat_track",
    "get_surface",
    "get_vehicle",
    "grade_track",
    "sample_vehicle",
    "split_mu_track",
]
