"""Scripted drivers: a speed controller, a path follower, and open-loop steering profiles.

A driver sees what a controller in a real car sees: the observation (IMU, wheel speeds, steering, torques,
GNSS position and heading), the reference path and speed, the vehicle's nominal parameters, and a
*velocity source*: a callable ``(obs, info) -> (vx, vy)`` [m/s], or ``(vx, vy, vx_std, vy_std)`` when the
estimates come with their standard deviations [m/s] (an ensemble). The default source reads the ground
truth from ``info``; an online estimator can be plugged in instead. With sigma the controllers act on what
they can trust: the path follower shrinks an uncertain sideslip toward zero (``trusted_vy``) and the traction
control and ABS widen their slip thresholds by the speed's 2-sigma (``SpeedController``). Drivers return the
env's normalised action ``[steer, longitudinal]`` in [-1, 1] (see ``vvenv.envs.base.VehicleEnv``).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from vvenv.scenarios.path import ReferencePath
from vvenv.simulator.analysis import road_load, understeer_gradient
from vvenv.simulator.vehicles import VehicleParams

VelocitySource = Callable[[dict, dict], tuple[float, ...]]

# Prior spread of vy [m/s] the path follower shrinks an uncertain estimate with: the RMS of the true vy over
# the held-out Table 2 tests (docs/report.md: the RMSE of vy = 0 there, 0.336 m/s).
VY_PRIOR_STD = 0.336


def trusted_vy(vy: float, vy_std: float, prior_std: float = VY_PRIOR_STD) -> float:
    """The minimum-mean-square-error vy [m/s] from an estimate ``vy`` with standard deviation ``vy_std`` and a
    zero-mean prior of ``prior_std`` (both Gaussian): vy p^2 / (p^2 + sigma^2). A confident estimate passes
    almost unchanged (sigma = 0.03 m/s: 0.99 of it), an unsure one fades toward 0 (sigma = p: half)."""
    p2 = prior_std * prior_std
    return vy * p2 / (p2 + vy_std * vy_std)


def truth_velocity(obs: dict, info: dict) -> tuple[float, float]:
    """The ground-truth (vx, vy) at the CG in the body frame [m/s] from the env's ``info``."""
    return info["vx"], info["vy"]


def speed_profile(path: ReferencePath, speed: float, lateral_limit: float, decel_limit: float = 3.0) -> np.ndarray:
    """Target speed [m/s] at each path point: ``speed``, capped so that v^2 |kappa| <= ``lateral_limit``
    [m/s^2], with braking ahead of curves at ``decel_limit`` [m/s^2] (a backward pass) and acceleration
    after them at the same rate (a forward pass)."""
    kappa = np.maximum(np.abs(path.curvature), 1e-9)
    v = np.minimum(speed, np.sqrt(lateral_limit / kappa))
    ds = path.ds
    for i in range(len(v) - 2, -1, -1):
        v[i] = min(v[i], math.sqrt(v[i + 1] ** 2 + 2 * decel_limit * ds))
    for i in range(1, len(v)):
        v[i] = min(v[i], math.sqrt(v[i - 1] ** 2 + 2 * decel_limit * ds))
    return v


def _unit(value: float) -> float:
    """``value`` clipped to [-1, 1]; NaN stays NaN (the env then refuses the action, as np.clip would leave it)."""
    return value if value != value else min(1.0, max(-1.0, value))


def _action(steer: float, longitudinal: float) -> np.ndarray:
    """The env's normalised action [steer, longitudinal], each clipped to [-1, 1], as float32 (clipping before
    the cast gives the same values as after: -1 and 1 are float32 numbers)."""
    return np.array([_unit(steer), _unit(longitudinal)], dtype=np.float32)


class SpeedController:
    """Speed hold: a PI law on the speed error gives an acceleration demand, turned into the normalised
    longitudinal command through the vehicle's mass and its full-throttle and full-brake forces.

    Args:
        vehicle: nominal parameters (mass, tire radius, torque limits, drivetrain).
        kp: proportional gain [1/s] (acceleration per speed error); ki: integral gain [1/s^2].
        max_accel, max_decel: limits of the acceleration demand [m/s^2].
    """

    def __init__(self, vehicle: VehicleParams, kp: float = 1.5, ki: float = 0.4, max_accel=4.0, max_decel=8.0):
        self.vehicle, self.kp, self.ki = vehicle, kp, ki
        self.max_accel, self.max_decel = max_accel, max_decel
        self.drive_force = sum(vehicle.drive_torques()) / vehicle.tire_radius  # full throttle [N]
        self.brake_force = 2 * vehicle.max_brake_torque / vehicle.tire_radius  # front + rear shares sum to 1 [N]
        self.integral = 0.0
        self.traction = self.antilock = 1.0  # allowed shares of the drive and brake commands [-]
        self.driven = [i for i, share in enumerate(vehicle.drive_shares()) if share > 0]  # driven wheels

    def reset(self, grade_accel: float = 0.0) -> None:
        """Start an episode; ``grade_accel`` [m/s^2] presets the integrator with a known slope load
        (e.g. the accelerometer's ax at constant speed on a grade, which reads g sin(theta))."""
        self.integral = grade_accel
        self.traction = self.antilock = 1.0

    def __call__(self, speed: float, target: float, dt: float, wheel_speed=None, speed_std: float = 0.0) -> float:
        """Normalised longitudinal command in [-1, 1] for the measured ``speed`` and ``target`` [m/s].

        With ``wheel_speed`` (the four measured wheel speeds [rad/s]) it also acts as traction control and
        ABS: while a driven wheel's slip ratio against ``speed`` exceeds +0.05 (a wheel's exceeds -0.08
        braking) the allowed share of the command drops by 30 % per step, and recovers by 4 % per step
        otherwise (additive increase, multiplicative decrease, as simple TCS/ABS logic does). ``speed_std``
        [m/s]: the speed's standard deviation; both thresholds move out by its 2-sigma slip, 2 speed_std /
        speed, so that an unsure speed does not cut the drive or the brakes for a slip it cannot see.
        """
        u = self._command(speed, target, dt)
        if wheel_speed is None or speed < 1.0:
            return u
        radius = self.vehicle.tire_radius
        slips = [(w * radius - speed) / speed for w in np.asarray(wheel_speed, dtype=np.float64).tolist()]
        margin = 2.0 * speed_std / speed
        if u > 0:
            driven = max(slips[i] for i in self.driven)
            spinning = driven > 0.05 + margin
            self.traction = 0.7 * self.traction if spinning else min(1.0, self.traction + 0.04)
            return u * self.traction
        locking = min(slips) < -0.08 - margin
        self.antilock = 0.7 * self.antilock if locking else min(1.0, self.antilock + 0.04)
        return u * self.antilock

    def _command(self, speed: float, target: float, dt: float) -> float:
        v = self.vehicle
        error = target - speed
        demand = self.kp * error + self.integral
        saturated = demand > self.max_accel or demand < -self.max_decel
        if not saturated:  # anti-windup: integrate only while the demand is feasible
            self.integral += self.ki * error * dt
        demand = min(self.max_accel, max(-self.max_decel, demand))
        force = v.mass * demand + (road_load(v, speed) if speed > 0.1 else 0.0)
        if target <= 0.05 and speed < 0.3:
            return -0.3  # hold at standstill on the brakes
        return force / self.drive_force if force >= 0 else force / self.brake_force


class PathFollower:
    """Path tracking at the CG: curvature feed-forward plus a pure-pursuit-like correction, and the speed
    controller.

    The commanded path curvature is kappa(s + v t_p) + 2 (-e - L_a e_psi) / L_a^2: the path's curvature
    previewed ``preview`` seconds ahead (steering and tire lag), plus the curvature of the arc that brings
    the CG back onto the path over the look-ahead L_a = max(``min_lookahead``, ``lookahead_time`` v), with e
    the CG's lateral offset and e_psi the error of its course angle (heading + sideslip atan(vy/vx), from
    the velocity source). The mean road-wheel angle is (L + K v^2) kappa, K the nominal vehicle's
    understeer gradient (single-track model).
    """

    def __init__(
        self,
        vehicle: VehicleParams,
        path: ReferencePath,
        target_speed: np.ndarray | float,
        velocity_source: VelocitySource = truth_velocity,
        lookahead_time: float = 0.5,
        min_lookahead: float = 3.0,
        preview: float = 0.05,
        surface: str = "dry",
    ):
        self.vehicle, self.path, self.velocity_source = vehicle, path, velocity_source
        self.target_speed = np.broadcast_to(np.asarray(target_speed, dtype=float), path.x.shape)
        self.lookahead_time, self.min_lookahead, self.preview = lookahead_time, min_lookahead, preview
        self.understeer = understeer_gradient(vehicle, surface)
        self.speed = SpeedController(vehicle)
        self.s = None

    def reset(self, obs: dict, info: dict) -> None:
        self.s = None
        self.speed.reset(grade_accel=float(obs["acceleration"][0]))

    def __call__(self, obs: dict, info: dict, dt: float) -> np.ndarray:
        v = self.vehicle
        x, y = np.asarray(obs["position"], dtype=np.float64).tolist()
        heading = float(obs["heading"][0])
        vx, vy, *sigma = self.velocity_source(obs, info)
        if not math.isfinite(vx):  # a failed estimate: a NaN action, which the env refuses (InvalidCommandError)
            return _action(math.nan, math.nan)
        vx_std = sigma[0] if sigma else 0.0
        if sigma:
            vy = trusted_vy(vy, sigma[1])
        speed = max(vx, 0.0)
        self.s, lateral = self.path.project(x, y, self.s)
        i = self.path.index_at(self.s)
        # The CG moves along heading + sideslip, not along the heading: track the course angle.
        course = heading + (math.atan2(vy, vx) if vx > 0.5 else 0.0)
        heading_error = (course - self.path.heading[i] + math.pi) % (2 * math.pi) - math.pi
        lookahead = max(self.min_lookahead, self.lookahead_time * speed)
        kappa = float(self.path.curvature[self.path.index_at(self.s + speed * self.preview)])
        kappa += 2.0 * (-lateral - lookahead * math.sin(heading_error)) / (lookahead * lookahead)
        steer = (v.wheelbase + self.understeer * speed * speed) * kappa
        longitudinal = self.speed(vx, float(self.target_speed[i]), dt, obs["wheel_speed"], vx_std)
        return _action(steer / v.max_road_wheel_angle, longitudinal)


class SteerProfileDriver:
    """Open-loop steering ``profile(t)`` [rad of mean road-wheel angle] with the speed held at ``speed``."""

    def __init__(
        self,
        vehicle: VehicleParams,
        profile: Callable[[float], float],
        speed: float,
        velocity_source: VelocitySource = truth_velocity,
    ):
        self.vehicle, self.profile, self.target, self.velocity_source = vehicle, profile, speed, velocity_source
        self.speed = SpeedController(vehicle)
        self.time = 0.0

    def reset(self, obs: dict, info: dict) -> None:
        self.time = 0.0
        self.speed.reset(grade_accel=float(obs["acceleration"][0]))

    def __call__(self, obs: dict, info: dict, dt: float) -> np.ndarray:
        vx, _vy, *sigma = self.velocity_source(obs, info)
        steer = self.profile(self.time)
        self.time += dt
        longitudinal = self.speed(vx, self.target, dt, obs["wheel_speed"], sigma[0] if sigma else 0.0)
        return _action(steer / self.vehicle.max_road_wheel_angle, longitudinal)


def step_profile(amplitude: float, start: float = 1.0, ramp: float = 0.15, hold: float = 4.0) -> Callable:
    """Step steer: 0 until ``start`` [s], a linear ramp of ``ramp`` [s] (<= 0.15 s) to ``amplitude`` [rad],
    held for ``hold`` [s], then a ramp back to 0."""

    def profile(t: float) -> float:
        if t < start:
            return 0.0
        if t < start + ramp:
            return amplitude * (t - start) / ramp
        if t < start + ramp + hold:
            return amplitude
        return amplitude * max(0.0, 1.0 - (t - start - ramp - hold) / ramp)

    return profile


def sine_profile(amplitude: float, frequency: float = 0.5, cycles: float = 3.0, start: float = 1.0) -> Callable:
    """Continuous sine steering: amplitude [rad] at ``frequency`` [Hz] for ``cycles`` periods after ``start``."""
    end = start + cycles / frequency

    def profile(t: float) -> float:
        return amplitude * math.sin(2 * math.pi * frequency * (t - start)) if start <= t < end else 0.0

    return profile


def lock_to_lock_profile(max_angle: float, rate: float, start: float = 0.5, dwell: float = 0.5) -> Callable:
    """Parking steer: 0 -> +max -> -max -> +max -> 0 at ``rate`` [rad/s], dwelling ``dwell`` [s] at each lock."""
    legs = [(0.0, max_angle), (max_angle, -max_angle), (-max_angle, max_angle), (max_angle, 0.0)]
    times = []
    t = start
    for a, b in legs:
        duration = abs(b - a) / rate
        times.append((t, t + duration, a, b))
        t += duration + dwell

    def profile(t: float) -> float:
        angle = 0.0
        for t0, t1, a, b in times:
            if t < t0:
                break
            angle = b if t >= t1 else a + (b - a) * (t - t0) / (t1 - t0)
        return angle

    profile.duration = t  # type: ignore[attr-defined]
    return profile
