"""The base Gymnasium env: one car (``VehicleSim``) on one manoeuvre's course.

Subclasses (``vvenv.envs.maneuvers``) fill three hooks: ``make_course`` (where), ``make_driver`` (the
scripted driver) and, for open-loop manoeuvres, ``duration`` (how long). Everything else is here: spaces,
action mapping, observation, reward, termination, info, rendering.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, replace

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from vvenv.envs import METADATA
from vvenv.envs.render import top_down
from vvenv.errors import InvalidCommandError, InvalidParameterError, ResetNeededError, UnknownNameError
from vvenv.scenarios.courses import Course, cone_distance
from vvenv.scenarios.drivers import VelocitySource, truth_velocity
from vvenv.simulator.sensors import CHANNEL_INDEX, SensorConfig
from vvenv.simulator.sim import Command, Sample, SimConfig, VehicleSim
from vvenv.simulator.surfaces import get_surface
from vvenv.simulator.vehicles import VehicleParams, get_vehicle

OBS_SLICES = {  # the observation keys in the sensor vector followed by GNSS x, y, heading: (first, last + 1)
    **{
        key: (CHANNEL_INDEX[first], CHANNEL_INDEX[last] + 1)
        for key, first, last in (
            ("acceleration", "ax", "az"),
            ("angular_rate", "roll_rate", "yaw_rate"),
            ("wheel_speed", "omega_fl", "omega_rr"),
            ("steering_wheel_angle", "steering_wheel_angle", "steering_wheel_angle"),
            ("drive_torque", "drive_torque_fl", "drive_torque_rr"),
            ("brake_torque", "brake_torque_fl", "brake_torque_rr"),
        )
    },
    "position": (len(CHANNEL_INDEX), len(CHANNEL_INDEX) + 2),
    "heading": (len(CHANNEL_INDEX) + 2, len(CHANNEL_INDEX) + 3),
}
ACTION_MODES = ("normalized", "wheel_torques")
STEER_INPUTS = ("road_wheel", "steering_wheel")
SPIN_OUT_SIDESLIP = math.radians(45.0)  # |sideslip| beyond which the car has spun out [rad]
ROLLOVER_ANGLE = math.radians(45.0)  # |roll| or |pitch| beyond which the car has rolled over [rad]
TERMINAL_PENALTY = -10.0  # reward of a step that ends the episode by a failure
OBS_KEYS = (  # the observation's sensor keys, in the order of the simulator's channels (recorders keep it)
    "acceleration",
    "angular_rate",
    "wheel_speed",
    "steering_wheel_angle",
    "drive_torque",
    "brake_torque",
    "position",
    "heading",
)


@dataclass(frozen=True)
class EnvConfig:
    """Per-episode settings; every field can be overridden for one episode through ``reset(options={...})``.

    Attributes:
        vehicle: catalog name or VehicleParams.
        surface: surface name (dry, wet, snow, ice/icy).
        grade: road grade [%] (positive uphill along the course), where the manoeuvre supports it.
        speed_kph: test speed [km/h].
        initial_speed_kph: speed at the start [km/h]; None starts at the test speed. The driver then
            accelerates or brakes to the test speed during the run-up.
        mirror: drive the manoeuvre's mirror image (the course reflected in its x axis, open-loop steering
            negated): the same test turning the other way.
    """

    vehicle: str | VehicleParams
    surface: str
    grade: float
    speed_kph: float
    initial_speed_kph: float | None = None
    mirror: bool = False


class VehicleEnv(gym.Env):
    """Base class; see the subclasses' docstrings (the env cards) for each manoeuvre.

    Observation (``Dict``, float32, sensors only; ground truth is in ``info``):
        acceleration (3,): specific force ax, ay, az in the body frame [m/s^2] (gravity included).
        angular_rate (3,): roll, pitch, yaw rate [rad/s].
        wheel_speed (4,): wheel angular speeds FL, FR, RL, RR [rad/s].
        steering_wheel_angle (1,): [rad].
        drive_torque (4,), brake_torque (4,): applied per wheel [N m].
        position (2,): RTK GNSS position x, y [m]; heading (1,): GNSS heading [rad] (for path following).
        vx_hat, vy_hat (1,): with ``gym.make(id, estimator="default")`` (the rear-axle filter; or ``"fnn"``, a
            path to an estimator.npz: the trained FNNs), the online estimates [m/s] (and the stds the estimator
            declares), added by ``vvenv.envs.wrappers.VelocityEstimates``.

    Actions (``action_mode``):
        "normalized": Box(-1, 1, (2,)): [steer, longitudinal]. steer * max road-wheel angle is the target
            mean road-wheel angle; longitudinal > 0 drives (full throttle at 1, split by the drivetrain),
            < 0 brakes (full brake at -1, split by the brake balance).
        "wheel_torques": Box (9,): [angle, drive torque FL..RR [N m], brake torque FL..RR [N m]]; the angle
            is the road-wheel angle [rad] or, with ``steer_input="steering_wheel"``, the steering-wheel
            angle [rad]. Bounds come from the vehicle's limits; non-driven wheels have drive bounds 0.
            The spaces are fixed for the env's life: a ``reset(options={"vehicle": ...})`` whose car has other
            bounds is refused (make a new env for it).
        Out-of-bounds values are clipped; wrong shapes and NaN raise ``InvalidCommandError``.

    Reward per step: 1 - 0.5 (e / 1 m)^2 - 0.5 ((v - v_ref) / max(v_ref, 5 m/s))^2 - 0.1 |a - a_prev|^2,
        with e the lateral error from the path (left out for open-loop manoeuvres), v the speed, a the
        normalised action; a step that ends the episode by a failure gets -10.

    Episode end: ``terminated`` when the course is done (distance along the path, or the open-loop
        profile's duration; ``info["is_success"]`` is True), or by a failure (``info["termination"]`` says
        which): the car leaves the road (|e| > the course's half width), leaves a lane of cones or touches a
        cone (a cone inside the body footprint), spins out (|sideslip| > 45 deg above 3 m/s) or rolls over
        (|roll| or |pitch| > 45 deg); ``truncated`` only by ``TimeLimit`` (600 s).

    Rendering: ``render_mode="rgb_array"``, a top-down frame; ``metadata["render_fps"]`` is the step rate.
    """

    metadata = METADATA
    maneuver = "base"
    default_speed_kph = 60.0
    speed_range_kph = (1.0, 200.0)
    grades_supported = True
    tracks_path = True

    def __init__(
        self,
        vehicle: str | VehicleParams = "e_class_sedan",
        surface: str = "dry",
        grade: float = 0.0,
        speed_kph: float | None = None,
        initial_speed_kph: float | None = None,
        mirror: bool = False,
        sensors: SensorConfig | None = None,
        sim_config: SimConfig | None = None,
        action_mode: str = "normalized",
        steer_input: str = "road_wheel",
        render_mode: str | None = None,
    ):
        if action_mode not in ACTION_MODES:
            raise UnknownNameError("action_mode", action_mode, list(ACTION_MODES))
        if steer_input not in STEER_INPUTS:
            raise UnknownNameError("steer_input", steer_input, list(STEER_INPUTS))
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise UnknownNameError("render_mode", render_mode, self.metadata["render_modes"])
        self.action_mode, self.steer_input, self.render_mode = action_mode, steer_input, render_mode
        self.sensor_config = sensors if sensors is not None else SensorConfig()
        self.sim_config = sim_config  # None: SimConfig.for_sensor_rate(sensors.rate_hz) (VehicleSim's default)
        self.metadata = {**self.metadata, "render_fps": self.sensor_config.rate_hz}  # one frame per step
        speed = self.default_speed_kph if speed_kph is None else speed_kph
        self.base_config = self._checked(EnvConfig(vehicle, surface, grade, speed, initial_speed_kph, mirror))
        self.config = self.base_config
        self.vehicle = get_vehicle(self.config.vehicle)
        self.observation_space = spaces.Dict(
            {
                "acceleration": spaces.Box(-200.0, 200.0, (3,), np.float32),
                "angular_rate": spaces.Box(-50.0, 50.0, (3,), np.float32),
                "wheel_speed": spaces.Box(-500.0, 500.0, (4,), np.float32),
                "steering_wheel_angle": spaces.Box(-20.0, 20.0, (1,), np.float32),
                "drive_torque": spaces.Box(-1e4, 1e4, (4,), np.float32),
                "brake_torque": spaces.Box(-1e4, 1e4, (4,), np.float32),  # noise can read below 0
                "position": spaces.Box(-1e5, 1e5, (2,), np.float32),
                "heading": spaces.Box(-1e4, 1e4, (1,), np.float32),
            }
        )
        self.action_space = self._action_space(self.vehicle)
        # The reward's smoothness term scales each action to [-1, 1] (the space is fixed for the env's life).
        low, high = self.action_space.low, self.action_space.high
        self._low, self._high = low.astype(np.float64), high.astype(np.float64)
        self._action_scale = np.maximum(np.maximum(np.abs(low), np.abs(high)), 1e-6)
        self._sim: VehicleSim | None = None
        self._sim_key = None
        self.course: Course | None = None
        self.sample: Sample | None = None

    # ------------------------------------------------------------------ hooks for subclasses
    def make_course(self, vehicle: VehicleParams, config: EnvConfig) -> Course:
        """The course (track, reference path, cones, start) of ``vehicle`` under ``config``; path manoeuvres
        also set ``reference_speeds``."""
        raise NotImplementedError

    def make_driver(self, velocity_source: VelocitySource = truth_velocity):
        """The scripted driver of this manoeuvre for the current episode (call after ``reset``)."""
        raise NotImplementedError

    def duration(self) -> float:
        """Length of an open-loop manoeuvre [s]; path manoeuvres end by distance instead."""
        return math.inf

    def target_speed(self, s: float) -> float:
        """Reference speed at arc length ``s`` [m/s]."""
        return self.config.speed_kph / 3.6

    # ------------------------------------------------------------------ configuration
    def _checked(self, config: EnvConfig) -> EnvConfig:
        get_vehicle(config.vehicle)
        get_surface(config.surface)
        for name in ("speed_kph", "grade", "initial_speed_kph"):
            value = getattr(config, name)
            if value is None and name == "initial_speed_kph":
                continue
            if isinstance(value, bool) or not isinstance(value, int | float | np.number):
                raise InvalidParameterError(f"{name} must be a number, got {type(value).__name__} {value!r}")
        lo, hi = self.speed_range_kph
        if not (math.isfinite(config.speed_kph) and lo <= config.speed_kph <= hi):
            raise InvalidParameterError(
                f"{self.maneuver}: speed_kph must be in [{lo:g}, {hi:g}] km/h, got {config.speed_kph}"
            )
        initial = config.initial_speed_kph
        if initial is not None and not (math.isfinite(initial) and 0 <= initial <= hi):
            raise InvalidParameterError(f"initial_speed_kph must be in [0, {hi:g}] km/h, got {initial}")
        if not math.isfinite(config.grade) or abs(config.grade) > 30:
            raise InvalidParameterError(f"grade must be a finite percentage in [-30, 30], got {config.grade}")
        if not isinstance(config.mirror, bool | np.bool_):
            raise InvalidParameterError(f"mirror must be True or False, got {config.mirror!r}")
        if config.grade != 0 and not self.grades_supported:
            raise InvalidParameterError(f"{self.maneuver} has no grade option; valid grade: 0")
        return config

    def _action_space(self, v: VehicleParams) -> spaces.Box:
        if self.action_mode == "normalized":
            return spaces.Box(-1.0, 1.0, (2,), np.float32)
        angle = v.max_road_wheel_angle * (v.steering_ratio if self.steer_input == "steering_wheel" else 1.0)
        drive = [v.max_drive_torque if s > 0 else 0.0 for s in v.drive_shares()]
        low = np.array([-angle, *(-d for d in drive), 0, 0, 0, 0], np.float32)
        high = np.array([angle, *drive, *(v.max_brake_torque,) * 4], np.float32)
        return spaces.Box(low, high, (9,), np.float32)

    def command(self, action) -> Command:
        """Map an action of the action space to a simulator command (clipped to the space)."""
        return self._command(self._clipped(action))

    def _clipped(self, action) -> np.ndarray:
        """The action as float64, clipped to the space; ``InvalidCommandError`` for a wrong shape, NaN or inf."""
        try:
            a = np.asarray(action, dtype=np.float64)
        except (TypeError, ValueError) as err:  # a string, a dict, a ragged list
            raise InvalidCommandError(
                f"action must be {self.action_space.shape[0]} numbers for action_mode={self.action_mode!r} (an array "
                f"of the action space), got {type(action).__name__} {action!r:.80}"
            ) from err
        if a.shape != self.action_space.shape:
            raise InvalidCommandError(
                f"action must have shape {self.action_space.shape} for action_mode={self.action_mode!r}, got {a.shape}"
            )
        if not np.isfinite(a).all():
            raise InvalidCommandError(f"action has NaN or infinite values: {a}")
        return np.minimum(np.maximum(a, self._low), self._high)  # np.clip's result, without its overhead

    def _command(self, a: np.ndarray) -> Command:
        """The simulator command of a clipped action (``_clipped``)."""
        v = self.vehicle
        if self.action_mode == "normalized":
            steer = float(a[0]) * v.max_road_wheel_angle
            if a[1] >= 0:
                return Command(steer=steer, drive_torque=v.drive_torques(float(a[1])))
            front, rear = v.brake_front_share, 1.0 - v.brake_front_share
            scale = -float(a[1]) * v.max_brake_torque / max(front, rear)
            return Command(steer=steer, brake_torque=(scale * front, scale * front, scale * rear, scale * rear))
        steer = float(a[0]) / (v.steering_ratio if self.steer_input == "steering_wheel" else 1.0)
        return Command(steer=steer, drive_torque=tuple(a[1:5].tolist()), brake_torque=tuple(a[5:9].tolist()))

    # ------------------------------------------------------------------ gym API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        options = dict(options or {})
        valid = {"vehicle", "surface", "grade", "speed_kph", "initial_speed_kph", "mirror"}
        unknown = set(options) - valid
        if unknown:
            raise InvalidParameterError(f"unknown reset options {sorted(unknown)}; valid: {', '.join(sorted(valid))}")
        # Options hold for this episode only: each reset starts from the constructor's settings.
        self.config = self._checked(replace(self.base_config, **options)) if options else self.base_config
        vehicle = get_vehicle(self.config.vehicle)
        if vehicle != self.vehicle:
            if self._action_space(vehicle) != self.action_space:
                raise InvalidParameterError(
                    f"reset option vehicle={vehicle.name!r} would change the action space (its wheel_torques "
                    f"bounds differ from {self.vehicle.name!r}'s) and spaces are fixed for an env's life; make a "
                    f"new env with vehicle={vehicle.name!r}, or use action_mode='normalized'"
                )
            self.vehicle = vehicle
        self.course = self.make_course(self.vehicle, self.config)
        if self.config.mirror:
            self.course = self.course.mirrored()
        key = (self.vehicle, self.course.track)
        if key != self._sim_key:
            if self._sim is not None:
                self._sim.close()
            self._sim = VehicleSim(self.vehicle, self.course.track, config=self.sim_config, sensors=self.sensor_config)
            self._sim_key = key
        x, y, yaw = self.course.start
        initial = self.config.initial_speed_kph
        speed = self.target_speed(0.0) if initial is None else initial / 3.6
        sim_seed = np.random.default_rng(self.np_random.integers(2**63))
        self.sample = self._sim.reset(x=x, y=y, yaw=yaw, speed=speed, seed=sim_seed)
        self._s = self.course.path.project(x, y)[0]
        self._prev_action = np.zeros(self.action_space.shape, np.float32)
        self._trace = [(x, y)]
        self.cone_hits = 0
        order = np.argsort(self.course.cones[:, 0], kind="stable")
        self._cones_by_x = self.course.cones[order]
        self._cone_xs = self._cones_by_x[:, 0].tolist()
        self._cone_points = self._cones_by_x.tolist()  # [x, y] of each, for the step's scalar pre-test
        obs, info = self._observe(termination="")
        return obs, info

    def step(self, action):
        if self._sim is None or self.sample is None:
            raise ResetNeededError("call reset() before step()")
        clipped = self._clipped(action)
        self.sample = self._sim.step(self._command(clipped))
        truth = self.sample.truth
        self._s, lateral = self.course.path.project(truth.position[0], truth.position[1], self._s)
        self._trace.append(truth.position[:2])
        failure = self._failure(truth, lateral)
        obs, info = self._observe(termination=failure, lateral=lateral)
        # The smoothness term sees the action the car got: clipped to the space, scaled to [-1, 1].
        action_n = (clipped / self._action_scale).astype(np.float32)
        reward = TERMINAL_PENALTY if failure else self._reward(truth, lateral, action_n, info["target_speed"])
        self._prev_action = action_n
        success = not failure and info["progress"] >= 1.0
        info["is_success"] = success
        return obs, reward, bool(failure) or success, False, info

    def close(self):
        if self._sim is not None:
            self._sim.close()
            self._sim = None
            self._sim_key = None

    # ------------------------------------------------------------------ pieces of a step
    def _progress(self) -> float:
        if self.tracks_path:
            return min(1.0, max(0.0, self._s / self.course.finish))
        return min(1.0, self.sample.time / self.duration())

    def _reward(self, truth, lateral: float, action: np.ndarray, v_ref: float) -> float:
        """The step's reward (class docstring) for the reference speed ``v_ref`` [m/s] at the car's arc length."""
        speed = math.hypot(truth.vx, truth.vy)
        path = 0.5 * lateral * lateral if self.tracks_path else 0.0
        speed_term = 0.5 * ((speed - v_ref) / max(v_ref, 5.0)) ** 2
        change = action - self._prev_action
        smooth = 0.1 * float((change * change).sum())  # in float32, as the actions are
        return 1.0 - path - speed_term - smooth

    def _failure(self, truth, lateral: float) -> str:
        """Why the episode ends by failure ("" if it does not)."""
        if abs(truth.roll) > ROLLOVER_ANGLE or abs(truth.pitch - self._road_pitch()) > ROLLOVER_ANGLE:
            return "rollover"
        if math.hypot(truth.vx, truth.vy) > 3.0 and abs(truth.sideslip) > SPIN_OUT_SIDESLIP:
            return "spin_out"
        if abs(lateral) > self.course.half_width:
            return "off_road"
        if self._outside_cones(truth):
            return "cones"
        return ""

    def _road_pitch(self) -> float:
        grades = [g for g, s in zip(self.sample.truth.grade, self.sample.truth.surface, strict=True) if s]
        return -math.atan(sum(grades) / len(grades) / 100.0) if grades else 0.0

    def _outside_cones(self, truth) -> bool:
        """The car touched a cone (a cone inside the body footprint: the body rectangle with rounded corners,
        ``vvenv.scenarios.courses.cone_distance``) or went round a lane of cones (its CG outside a gate's lane while
        level with it)."""
        course = self.course
        x, y = truth.position[0], truth.position[1]
        for gate in course.gates:
            if gate.x0 <= x <= gate.x1 and not gate.y_right <= y <= gate.y_left:
                self.cone_hits += 1
                return True
        if not course.cones_touch or not len(course.cones):
            return False
        v = self.vehicle
        half_length, half_width = 0.5 * v.body_length, 0.5 * v.body_width
        # Only a cone within the body's half diagonal of the CG can be inside the body: those, by their x; of them
        # only those inside the body's rectangle (|along| <= half length, |across| <= half width: outside it
        # cone_distance is >= 0) go to cone_distance, which decides.
        reach = math.hypot(half_length, half_width)
        xs = self._cone_xs
        first, last = bisect.bisect_left(xs, x - reach), bisect.bisect_right(xs, x + reach)
        if first == last:
            return False
        c, s = math.cos(truth.yaw), math.sin(truth.yaw)
        near = [
            i
            for i, (cx, cy) in enumerate(self._cone_points[first:last], first)
            if abs((cx - x) * c + (cy - y) * s) <= half_length and abs(-(cx - x) * s + (cy - y) * c) <= half_width
        ]
        if not near:
            return False
        hit = cone_distance(self._cones_by_x[near], x, y, truth.yaw, half_length, half_width)[0] < 0.0
        if hit.any():
            self.cone_hits += int(hit.sum())
            return True
        return False

    def _observe(self, termination: str, lateral: float | None = None):
        sample = self.sample
        x = sample.sensors
        truth = sample.truth
        position, heading = self._sim.sensor_model.gnss(truth.position[:2], truth.yaw)
        # One cast into this step's own array (nothing else holds or writes it); the keys are views of its slices.
        x = np.concatenate((x, position, (heading,))).astype(np.float32)
        obs = {key: x[lo:hi] for key, (lo, hi) in OBS_SLICES.items()}
        if lateral is None:
            lateral = self.course.path.project(truth.position[0], truth.position[1], self._s)[1]
        info = {
            "time": sample.time,
            "vx": truth.vx,
            "vy": truth.vy,
            "yaw_rate": truth.yaw_rate,
            "truth": truth,
            "maneuver": self.maneuver,
            "progress": self._progress(),
            "distance": self._s,
            "lateral_error": lateral,
            "target_speed": self.target_speed(self._s),
            "cone_hits": self.cone_hits,
            "termination": termination,
            "is_success": False,
        }
        return obs, info

    # ------------------------------------------------------------------ rendering
    def render(self):
        if self.render_mode != "rgb_array":
            return None
        return top_down(self.course, self.vehicle, self.sample.truth, self._trace)

    @property
    def simulator(self) -> VehicleSim | None:
        """The episode's ``VehicleSim`` (None before the first reset)."""
        return self._sim

    @property
    def sample_dt(self) -> float:
        """Time between steps [s] (the sensor period)."""
        return 1.0 / self.sensor_config.rate_hz

    @property
    def trace(self) -> np.ndarray:
        """The CG's x, y of every step of the episode so far [m]."""
        return np.array(self._trace)
