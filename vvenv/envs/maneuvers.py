"""The manoeuvre envs of the paper's Table 2, each a thin subclass of ``VehicleEnv`` (its env card)."""

from __future__ import annotations

import numpy as np

from vvenv.envs.base import EnvConfig, VehicleEnv
from vvenv.envs.wrappers import VelocityEstimates
from vvenv.errors import InvalidParameterError
from vvenv.scenarios.courses import Course, iso_double_lane_change, iso_obstacle_avoidance, open_pad, slalom
from vvenv.scenarios.drivers import (
    PathFollower,
    SteerProfileDriver,
    VelocitySource,
    lock_to_lock_profile,
    sine_profile,
    speed_profile,
    step_profile,
    truth_velocity,
)
from vvenv.scenarios.roads import ROADS
from vvenv.simulator.analysis import steer_for_lateral_acceleration
from vvenv.simulator.surfaces import get_surface
from vvenv.simulator.vehicles import G, VehicleParams


class _PathEnv(VehicleEnv):
    """A manoeuvre driven along a reference path at a speed profile (closed-loop driver)."""

    lateral_limit = 0.6  # speed profiles keep v^2 |kappa| <= this share of mu g
    reference_speeds: np.ndarray | None = None  # target speed at each path point [m/s]

    def make_course(self, vehicle: VehicleParams, config: EnvConfig) -> Course:
        course = self._layout(vehicle, config)
        mu = get_surface(config.surface).mu
        self.reference_speeds = speed_profile(course.path, config.speed_kph / 3.6, self.lateral_limit * mu * G)
        return course

    def _layout(self, vehicle: VehicleParams, config: EnvConfig) -> Course:
        raise NotImplementedError

    def target_speed(self, s: float) -> float:
        return float(self.reference_speeds[self.course.path.index_at(s)])

    def make_driver(self, velocity_source: VelocitySource = truth_velocity) -> PathFollower:
        return PathFollower(
            self.vehicle, self.course.path, self.reference_speeds, velocity_source, surface=self.config.surface
        )


class _ConstantSpeedPathEnv(_PathEnv):
    """Cone courses are driven at the test speed throughout (the speed is the test's parameter)."""

    def make_course(self, vehicle: VehicleParams, config: EnvConfig) -> Course:
        course = self._layout(vehicle, config)
        self.reference_speeds = np.full(course.path.x.shape, config.speed_kph / 3.6)
        return course


class DoubleLaneChangeEnv(_ConstantSpeedPathEnv):
    """ISO 3888-1 double lane change (``vvenv/DoubleLaneChange-v0``).

    Course: sections 15 / 30 / 25 / 25 / 15 m (+ 15 m exit) after a 40 m run-up, lanes 1.1b + 0.25,
    1.2b + 0.25 and 1.3b + 0.25 m wide (b: body width), offset lane 3.5 m to the left. The car starts at the
    test speed; the scripted driver holds it. ``grade`` [%] puts the course on a constant grade (uphill for
    positive values). Default 60 km/h. Spaces, reward and episode end: see ``VehicleEnv``.
    """

    maneuver = "double_lane_change"
    default_speed_kph = 60.0
    speed_range_kph = (5.0, 160.0)

    def _layout(self, vehicle, config):
        return iso_double_lane_change(vehicle, config.surface, grade_percent=config.grade)


class TightDoubleLaneChangeEnv(_ConstantSpeedPathEnv):
    """ISO 3888-2 obstacle avoidance, the paper's "tight DLC" (``vvenv/TightDoubleLaneChange-v0``).

    Sections 12 / 13.5 / 11 / 12.5 / 12 m, lanes 1.1b + 0.25, b + 1 and 1.3b + 0.25 (>= 3) m wide, lane 3
    starting 1 m left of lane 1. Default 40 km/h; ``grade`` as for the DLC.
    """

    maneuver = "tight_double_lane_change"
    default_speed_kph = 40.0
    speed_range_kph = (5.0, 130.0)

    def _layout(self, vehicle, config):
        return iso_obstacle_avoidance(vehicle, config.surface, grade_percent=config.grade)


class SlalomEnv(_ConstantSpeedPathEnv):
    """Slalom through 7 cones ``spacing`` m apart (18 m magazine test; 30.5 m also used)
    (``vvenv/Slalom-v0``). Touching a cone ends the episode. Default 30 km/h; flat only."""

    maneuver = "slalom"
    default_speed_kph = 30.0
    speed_range_kph = (5.0, 120.0)
    grades_supported = False

    def __init__(self, *args, spacing: float = 18.0, **kwargs):
        self.spacing = spacing
        super().__init__(*args, **kwargs)

    def _layout(self, vehicle, config):
        return slalom(vehicle, config.surface, spacing=self.spacing)


class _OpenLoopEnv(VehicleEnv):
    """An open-loop steering manoeuvre on a wide pad at a held speed."""

    tracks_path = False

    def make_course(self, vehicle: VehicleParams, config: EnvConfig) -> Course:
        return open_pad(config.surface, grade_percent=config.grade)

    def profile(self):
        raise NotImplementedError

    def duration(self) -> float:
        return self.profile_end() + 1.0

    def make_driver(self, velocity_source: VelocitySource = truth_velocity) -> SteerProfileDriver:
        profile = self.profile()
        if self.config.mirror:  # the same manoeuvre turning the other way

            def mirrored(t: float, base=profile) -> float:
                return -base(t)

            profile = mirrored
        return SteerProfileDriver(self.vehicle, profile, self.config.speed_kph / 3.6, velocity_source)

    def _amplitude(self, lateral_acceleration: float) -> float:
        """Mean road-wheel angle for ``lateral_acceleration`` [m/s^2] in steady state at the test speed
        (single-track model of the vehicle), limited to the steering lock."""
        speed = max(self.config.speed_kph / 3.6, 0.5)
        delta = steer_for_lateral_acceleration(self.vehicle, speed, lateral_acceleration, self.config.surface)
        return min(delta, self.vehicle.max_road_wheel_angle)


class StepSteerEnv(_OpenLoopEnv):
    """Step steer, ISO 7401 style (``vvenv/StepSteer-v0``): 1 s straight, a ramp of 0.15 s to the
    amplitude that gives ``lateral_acceleration`` [m/s^2] (4 by default; 2 and 6 are also common) in steady
    state, held 4 s, then back to 0 and 1 s more. Speed held by the driver. Default 60 km/h."""

    maneuver = "step_steer"
    default_speed_kph = 60.0
    speed_range_kph = (5.0, 200.0)

    def __init__(self, *args, lateral_acceleration: float = 4.0, **kwargs):
        self.lateral_acceleration = lateral_acceleration
        super().__init__(*args, **kwargs)

    def profile(self):
        return step_profile(self._amplitude(self.lateral_acceleration), start=1.0, ramp=0.15, hold=4.0)

    def profile_end(self) -> float:
        return 1.0 + 0.15 + 4.0 + 0.15


class SineSteerEnv(_OpenLoopEnv):
    """Continuous sine steering (``vvenv/SineSteer-v0``): ``frequency`` [Hz] (0.5 by default) for
    ``cycles`` periods (3), amplitude sized for ``lateral_acceleration`` [m/s^2] (4) in steady state.
    Default 60 km/h."""

    maneuver = "sine_steer"
    default_speed_kph = 60.0
    speed_range_kph = (5.0, 200.0)

    def __init__(self, *args, frequency: float = 0.5, cycles: float = 3.0, lateral_acceleration=4.0, **kwargs):
        self.frequency, self.cycles, self.lateral_acceleration = frequency, cycles, lateral_acceleration
        super().__init__(*args, **kwargs)

    def profile(self):
        return sine_profile(self._amplitude(self.lateral_acceleration), self.frequency, self.cycles, start=1.0)

    def profile_end(self) -> float:
        return 1.0 + self.cycles / self.frequency


class ParkingSteerEnv(_OpenLoopEnv):
    """Parking steer (``vvenv/ParkingSteer-v0``): lock to lock and back (0, +lock, -lock, +lock, 0) at the
    steering rate limit, at standstill (speed_kph = 0, held on the brakes) or walking pace (e.g. 5 km/h)."""

    maneuver = "parking_steer"
    default_speed_kph = 0.0
    speed_range_kph = (0.0, 10.0)

    def profile(self):
        v = self.vehicle
        return lock_to_lock_profile(v.max_road_wheel_angle, v.max_steer_rate, start=0.5, dwell=0.5)

    def profile_end(self) -> float:
        return self.profile().duration


class _RoadEnv(_PathEnv):
    """A route on a highway-env road network or a loop road."""

    grades_supported = False
    road_name = ""

    def _layout(self, vehicle, config):
        kwargs = {"grade_percent": config.grade} if self.grades_supported else {}
        road = ROADS[self.road_name](config.surface, **kwargs)
        return Course(
            name=road.name,
            path=road.path,
            half_width=road.half_width,
            track=road.track,
            start=road.start,
            finish=road.path.length,
        )


class RoundaboutEnv(_RoadEnv):
    """Roundabout (``vvenv/Roundabout-v0``): highway-env's roundabout network (circle of 20 m radius,
    sine entries and exits), entered from the south and left by a later exit; the route is mirrored into
    pybullet's frame and smoothed across the gaps between lanes. Default 30 km/h, slowed in the circle so
    that v^2 kappa <= 0.6 mu g."""

    maneuver = "roundabout"
    default_speed_kph = 30.0
    speed_range_kph = (5.0, 80.0)
    road_name = "roundabout"


class HighwayMergeEnv(_RoadEnv):
    """Highway merge (``vvenv/HighwayMerge-v0``): highway-env's merge network, from the on-ramp into the
    right lane of the highway. Default 100 km/h."""

    maneuver = "highway_merge"
    default_speed_kph = 100.0
    speed_range_kph = (20.0, 160.0)
    road_name = "merge"


class LoopRoadEnv(_RoadEnv):
    """Loop road (``vvenv/LoopRoad-v0``): one lap of a closed loop (two straights, two half circles);
    ``grade`` [%] (17 in the paper) puts a hill with uphill and downhill sections at that grade on one
    straight. Default 40 km/h."""

    maneuver = "loop_road"
    default_speed_kph = 40.0
    speed_range_kph = (3.0, 100.0)
    road_name = "loop"
    grades_supported = True


def _creator(cls: type[VehicleEnv]):
    """The registered entry point of ``cls``: ``gym.make(id, estimator=...)`` wraps the env in
    ``VelocityEstimates`` (the one implementation of the online estimates in the observation), with its
    sensor monitor and bias compensation when ``estimator_monitor`` / ``estimator_bias_compensation``, and the
    estimator's ``estimator_backend`` (``VelocityEstimates(backend=...)``)."""

    def create(
        estimator=None, estimator_monitor=False, estimator_bias_compensation=False, estimator_backend="auto", **kwargs
    ):
        env = cls(**kwargs)
        if estimator is None:
            if estimator_monitor or estimator_bias_compensation or estimator_backend != "auto":
                raise InvalidParameterError(
                    "estimator_monitor / estimator_bias_compensation / estimator_backend need estimator=..."
                )
            return env
        return VelocityEstimates(
            env,
            estimator,
            monitor=estimator_monitor,
            bias_compensation=estimator_bias_compensation,
            backend=estimator_backend,
        )

    create.metadata = cls.metadata  # gym.make checks render modes against the creator's metadata
    create.__doc__ = cls.__doc__
    return create


create_double_lane_change = _creator(DoubleLaneChangeEnv)
create_tight_double_lane_change = _creator(TightDoubleLaneChangeEnv)
create_step_steer = _creator(StepSteerEnv)
create_sine_steer = _creator(SineSteerEnv)
create_slalom = _creator(SlalomEnv)
create_parking_steer = _creator(ParkingSteerEnv)
create_roundabout = _creator(RoundaboutEnv)
create_highway_merge = _creator(HighwayMergeEnv)
create_loop_road = _creator(LoopRoadEnv)
