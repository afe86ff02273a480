"""Sensor channels and composable sensor effects (bias, white noise, spikes, quantisation).

The simulator computes the ideal value of every channel once per sample; a :class:`SensorModel` built from
a :class:`SensorConfig` then applies its effects in order (bias, noise, spikes, quantisation), drawing all
randomness from one seeded generator so that the same seed gives the same bits.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from vvenv.errors import InvalidParameterError

WHEELS = ("fl", "fr", "rl", "rr")
SENSOR_CHANNELS: tuple[tuple[str, str], ...] = (
    ("ax", "m/s^2"),  # specific force along body x (includes gravity on grades)
    ("ay", "m/s^2"),
    ("az", "m/s^2"),
    ("roll_rate", "rad/s"),
    ("pitch_rate", "rad/s"),
    ("yaw_rate", "rad/s"),
    *((f"omega_{w}", "rad/s") for w in WHEELS),  # wheel angular speeds
    ("steering_wheel_angle", "rad"),
    *((f"drive_torque_{w}", "N m") for w in WHEELS),  # applied drive torque per wheel
    *((f"brake_torque_{w}", "N m") for w in WHEELS),  # applied brake torque per wheel
)
CHANNEL_NAMES = tuple(name for name, _ in SENSOR_CHANNELS)
CHANNEL_INDEX = {name: i for i, name in enumerate(CHANNEL_NAMES)}
ACCEL = slice(0, 3)
GYRO = slice(3, 6)
WHEEL_SPEED = slice(6, 10)
STEERING = slice(10, 11)
TORQUE = slice(11, 19)


@dataclass(frozen=True)
class SensorConfig:
    """Sensor rate and imperfections. Defaults are automotive-grade MEMS IMU and ABS wheel sensors.

    Attributes:
        rate_hz: sample rate [Hz]; must divide the physics rate.
        accel_noise, gyro_noise: white-noise std per sample [m/s^2], [rad/s].
        accel_bias, gyro_bias: std of a constant bias drawn per episode [m/s^2], [rad/s].
        wheel_speed_noise: white-noise std [rad/s]; steering_noise [rad]; torque_noise [N m].
        accel_lsb, gyro_lsb, wheel_speed_lsb, steering_lsb: quantisation steps [same units]; 0 disables.
        wheel_spike_rate: expected spikes per second per wheel [1/s] (paper Fig. 8: isolated spikes).
        wheel_spike_size: spike amplitude as a fraction of the wheel speed, plus 1 rad/s [-].
    """

    rate_hz: float = 100.0
    accel_noise: float = 0.05
    gyro_noise: float = 0.002
    accel_bias: float = 0.02
    gyro_bias: float = 0.001
    wheel_speed_noise: float = 0.05
    steering_noise: float = 0.001
    torque_noise: float = 2.0
    accel_lsb: float = 0.01
    gyro_lsb: float = 0.0005
    wheel_speed_lsb: float = 0.02
    steering_lsb: float = math.radians(0.1)
    wheel_spike_rate: float = 0.02
    wheel_spike_size: float = 0.3

    def __post_init__(self):
        for name, value in vars(self).items():
            if not math.isfinite(value) or value < 0:
                raise InvalidParameterError(f"sensor {name} must be finite and >= 0, got {value}")
        if self.rate_hz <= 0:
            raise InvalidParameterError(f"sensor rate_hz must be > 0, got {self.rate_hz}")

    @classmethod
    def ideal(cls, rate_hz: float = 100.0) -> SensorConfig:
        """Noise-free sensors: the exact physical values, for tests and for ground-truth studies."""
        zero = {name: 0.0 for name in vars(cls()) if name != "rate_hz"}
        return cls(rate_hz=rate_hz, **zero)

    @property
    def is_ideal(self) -> bool:
        """True when no effect is enabled."""
        return all(value == 0.0 for name, value in vars(self).items() if name != "rate_hz")


class Bias:
    """A constant offset per channel, drawn once per episode with std ``std``."""

    def __init__(self, channels: slice, std: float):
        self.channels, self.std, self.value = channels, std, 0.0

    def reset(self, rng: np.random.Generator) -> None:
        n = self.channels.stop - self.channels.start
        self.value = rng.normal(0.0, self.std, n)

    def apply(self, x: np.ndarray, rng: np.random.Generator) -> None:
        x[self.channels] += self.value


class WhiteNoise:
    """Independent Gaussian noise with std ``std`` on every sample."""

    def __init__(self, channels: slice, std: float):
        self.channels, self.std = channels, std
        self.n = channels.stop - channels.start

    def reset(self, rng: np.random.Generator) -> None:
        pass

    def apply(self, x: np.ndarray, rng: np.random.Generator) -> None:
        x[self.channels] += rng.normal(0.0, self.std, self.n)


class Spikes:
    """Isolated one-sample spikes (a wheel-speed sensor's tooth error): Poisson with ``rate`` per channel."""

    def __init__(self, channels: slice, rate_hz: float, size: float, sample_rate_hz: float):
        self.channels, self.size = channels, size
        self.probability = 1.0 - math.exp(-rate_hz / sample_rate_hz)
        self.n = channels.stop - channels.start

    def reset(self, rng: np.random.Generator) -> None:
        pass

    def apply(self, x: np.ndarray, rng: np.random.Generator) -> None:
        hit = rng.random(self.n) < self.probability
        if hit.any():
            values = x[self.channels]
            sign = np.where(rng.random(self.n) < 0.5, -1.0, 1.0)
            values += hit * sign * (self.size * np.abs(values) + 1.0)
            x[self.channels] = values


class Quantize:
    """Rounding to the sensor's least significant bit ``lsb``."""

    def __init__(self, channels: slice, lsb: float):
        self.channels, self.lsb = channels, lsb

    def reset(self, rng: np.random.Generator) -> None:
        pass

    def apply(self, x: np.ndarray, rng: np.random.Generator) -> None:
        x[self.channels] = np.round(x[self.channels] / self.lsb) * self.lsb


class SensorModel:
    """The chain of effects of a :class:`SensorConfig`, applied in place to one sample vector."""

    def __init__(self, config: SensorConfig):
        c = config
        candidates = [
            (c.accel_bias, lambda: Bias(ACCEL, c.accel_bias)),
            (c.gyro_bias, lambda: Bias(GYRO, c.gyro_bias)),
            (c.accel_noise, lambda: WhiteNoise(ACCEL, c.accel_noise)),
            (c.gyro_noise, lambda: WhiteNoise(GYRO, c.gyro_noise)),
            (c.wheel_speed_noise, lambda: WhiteNoise(WHEEL_SPEED, c.wheel_speed_noise)),
            (c.steering_noise, lambda: WhiteNoise(STEERING, c.steering_noise)),
            (c.torque_noise, lambda: WhiteNoise(TORQUE, c.torque_noise)),
            (c.wheel_spike_rate, lambda: Spikes(WHEEL_SPEED, c.wheel_spike_rate, c.wheel_spike_size, c.rate_hz)),
            (c.accel_lsb, lambda: Quantize(ACCEL, c.accel_lsb)),
            (c.gyro_lsb, lambda: Quantize(GYRO, c.gyro_lsb)),
            (c.wheel_speed_lsb, lambda: Quantize(WHEEL_SPEED, c.wheel_speed_lsb)),
            (c.steering_lsb, lambda: Quantize(STEERING, c.steering_lsb)),
        ]
        self.effects = [make() for enabled, make in candidates if enabled > 0]
        self.rng = np.random.default_rng(0)

    def reset(self, rng: np.random.Generator) -> None:
        """Start an episode: keep ``rng`` for the per-sample draws and redraw the biases."""
        self.rng = rng
        for effect in self.effects:
            effect.reset(rng)

    def apply(self, x: np.ndarray) -> np.ndarray:
        """Apply every effect to the ideal sample ``x`` in place; returns ``x``."""
        for effect in self.effects:
            effect.apply(x, self.rng)
        return x
