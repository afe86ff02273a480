"""Sensor channels and composable sensor effects (IMU mounting, bias, bias drift, white noise, spikes,
quantisation) and injected sensor faults (:class:`Fault`).

The simulator computes the ideal value of every channel once per sample, at the CG in the body frame; a
:class:`SensorModel` built from a :class:`SensorConfig` then moves the IMU channels to where the IMU is
mounted (lever arm and misalignment, :meth:`SensorModel.mount`) and applies its effects in order (bias, bias
drift, noise, spikes, quantisation, then the faults), drawing all randomness from one seeded generator so that
the same seed gives the same bits. The faults draw from a generator of their own, derived from that one's
state without drawing from it: a config with faults gives bit for bit the readings of the same config without
them, except on the faulted channel while its fault lasts. The ground truth stays at the CG.
"""

from __future__ import annotations

import hashlib
import json
import math
import numbers
from dataclasses import dataclass

import numpy as np

from vvenv.errors import InvalidParameterError, UnknownNameError
from vvenv.simulator.vehicles import WHEELS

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
SIGNED = {"imu_x", "imu_y", "imu_z"}  # settings that may be negative
KEPT_IN_IDEAL = {"rate_hz", "bias_drift_time"}  # not effects: ideal() keeps them
NOT_NUMBERS = {"faults"}  # settings that are not a number (checked on their own)

# The injectable sensor faults (kind -> what the channel reads while the fault lasts).
FAULT_KINDS: dict[str, str] = {
    "wheel_dropout": "the wheel-speed sensor reads 0 rad/s (broken wire or connector, lost tone-wheel signal)",
    "wheel_stuck": "the wheel-speed sensor holds its last reading (a frozen signal: stale CAN message, ECU fault)",
    "spike_burst": "spikes of +-magnitude [rad/s] on the wheel speed, Poisson at rate_hz (damaged tone wheel, EMI)",
    "yaw_rate_stuck": "the gyro's yaw-rate channel holds its last reading",
}
WHEEL_FAULT_KINDS = ("wheel_dropout", "wheel_stuck", "spike_burst")


@dataclass(frozen=True)
class Fault:
    """A sensor fault injected into one channel from ``start_s`` for ``duration_s`` (sample times t with
    start_s <= t < start_s + duration_s; ``math.inf`` for a permanent fault).

    Attributes:
        kind: one of :data:`FAULT_KINDS`.
        start_s: start time [s] from the episode start (>= 0); duration_s: length [s] (> 0, may be inf).
        channel: the wheel of a wheel fault, ``"fl"``, ``"fr"``, ``"rl"``, ``"rr"`` (or ``"omega_fl"`` ...);
            ``"yaw_rate"`` for ``yaw_rate_stuck`` (its default).
        magnitude: spike amplitude of ``spike_burst`` [rad/s] (> 0; each spike adds +-magnitude, sign drawn at
            random); must be 0 for the other kinds.
        rate_hz: expected spikes per second of ``spike_burst`` [1/s] (each sample has a spike with probability
            1 - exp(-rate_hz / sample rate)); 20 by default, a burst (the random isolated spikes of
            ``SensorConfig.wheel_spike_rate`` are 0.02 per second).
    """

    kind: str
    start_s: float
    duration_s: float
    channel: str | None = None
    magnitude: float = 0.0
    rate_hz: float = 20.0

    def __post_init__(self):
        if self.kind not in FAULT_KINDS:
            raise UnknownNameError("fault kind", self.kind, list(FAULT_KINDS))
        if not (isinstance(self.start_s, numbers.Real) and math.isfinite(self.start_s) and self.start_s >= 0):
            raise InvalidParameterError(f"fault start_s must be finite and >= 0 s, got {self.start_s!r}")
        if not (isinstance(self.duration_s, numbers.Real) and not math.isnan(self.duration_s) and self.duration_s > 0):
            raise InvalidParameterError(f"fault duration_s must be > 0 s (inf: permanent), got {self.duration_s!r}")
        if self.kind in WHEEL_FAULT_KINDS:
            wheel = self.channel.removeprefix("omega_") if isinstance(self.channel, str) else self.channel
            if wheel not in WHEELS:
                raise InvalidParameterError(
                    f"{self.kind} needs channel one of {', '.join(WHEELS)} (a wheel), got {self.channel!r}"
                )
            object.__setattr__(self, "channel", wheel)
        elif self.channel not in (None, "yaw_rate"):
            raise InvalidParameterError(f"{self.kind} has channel 'yaw_rate' only, got {self.channel!r}")
        else:
            object.__setattr__(self, "channel", "yaw_rate")
        for name in ("magnitude", "rate_hz"):
            value = getattr(self, name)
            if not (isinstance(value, numbers.Real) and math.isfinite(value) and value >= 0):
                raise InvalidParameterError(f"fault {name} must be finite and >= 0, got {value!r}")
        if self.kind == "spike_burst" and not (self.magnitude > 0 and self.rate_hz > 0):
            raise InvalidParameterError(
                f"spike_burst needs magnitude > 0 rad/s and rate_hz > 0, got {self.magnitude}, {self.rate_hz}"
            )
        if self.kind != "spike_burst" and self.magnitude != 0:
            raise InvalidParameterError(
                f"magnitude is a spike_burst setting; {self.kind} needs 0, got {self.magnitude}"
            )

    @property
    def channel_index(self) -> int:
        """The index of the faulted channel in :data:`CHANNEL_NAMES`."""
        return CHANNEL_INDEX["yaw_rate" if self.channel == "yaw_rate" else f"omega_{self.channel}"]

    @property
    def channel_name(self) -> str:
        """The faulted channel's name in :data:`CHANNEL_NAMES` (``omega_fl``, ..., ``yaw_rate``)."""
        return CHANNEL_NAMES[self.channel_index]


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
        gnss_position_noise: std of the RTK GNSS position the envs give drivers [m]; gnss_heading_noise [rad].
        imu_x, imu_y, imu_z: IMU position from the CG in the body frame [m] (x forward, y left, z up). ESC and
            airbag-module IMUs sit on the tunnel under the centre console (service manuals of the Chrysler
            Crossfire, Ford Fiesta 2011, Genesis GV80), a little ahead of and below the CG: (0.2, 0, -0.25) m
            is our estimate (no measured offsets were found).
        imu_misalignment: std of each of the three mounting angles (roll, pitch, yaw of the sensor axes
            against the body), drawn per episode [rad]; 0.5 deg (an estimate: +-0.5-2 deg is quoted for
            mounting tolerances; a 1 deg roll error leaks 0.17 m/s^2 of gravity into a_y).
        accel_bias_drift, gyro_bias_drift: stationary std of the slowly drifting bias (first-order Gauss-Markov
            from 0 at the episode start, on top of the constant bias) [m/s^2], [rad/s]; bias_drift_time: its
            correlation time [s]. ST's simulation profile of its automotive ASM330LHH IMU: 0.04, 0.003, 2000 s.
        faults: sensor faults to inject (:class:`Fault`), applied after every other effect, in order; none by
            default (a list is stored as a tuple).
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
    gnss_position_noise: float = 0.02
    gnss_heading_noise: float = 0.002
    imu_x: float = 0.2
    imu_y: float = 0.0
    imu_z: float = -0.25
    imu_misalignment: float = math.radians(0.5)
    accel_bias_drift: float = 0.04
    gyro_bias_drift: float = 0.003
    bias_drift_time: float = 2000.0
    faults: tuple[Fault, ...] = ()

    def __post_init__(self):
        if isinstance(self.faults, list):
            object.__setattr__(self, "faults", tuple(self.faults))
        if not isinstance(self.faults, tuple) or not all(isinstance(f, Fault) for f in self.faults):
            raise InvalidParameterError(f"sensor faults must be a tuple of Fault, got {self.faults!r}")
        for name, value in vars(self).items():
            if name in NOT_NUMBERS:
                continue
            if not math.isfinite(value) or (value < 0 and name not in SIGNED):
                raise InvalidParameterError(f"sensor {name} must be finite and >= 0, got {value}")
        if max(abs(self.imu_x), abs(self.imu_y), abs(self.imu_z)) > 3.0:
            raise InvalidParameterError("the IMU must be mounted within 3 m of the CG (imu_x, imu_y, imu_z)")
        if self.imu_misalignment > math.radians(10):
            raise InvalidParameterError(f"imu_misalignment must be at most 10 deg, got {self.imu_misalignment} rad")
        if self.bias_drift_time <= 0:
            raise InvalidParameterError(f"bias_drift_time must be > 0 s, got {self.bias_drift_time}")
        if self.rate_hz <= 0:
            raise InvalidParameterError(f"sensor rate_hz must be > 0, got {self.rate_hz}")

    @classmethod
    def ideal(cls, rate_hz: float = 100.0) -> SensorConfig:
        """Noise-free sensors: the exact physical values, for tests and for ground-truth studies."""
        zero = {name: 0.0 for name in vars(cls()) if name not in KEPT_IN_IDEAL | NOT_NUMBERS}
        return cls(rate_hz=rate_hz, **zero)

    @property
    def is_ideal(self) -> bool:
        """True when no effect is enabled (the IMU at the CG, aligned, without bias, noise or faults)."""
        numbers = (value == 0.0 for name, value in vars(self).items() if name not in KEPT_IN_IDEAL | NOT_NUMBERS)
        return all(numbers) and not self.faults


def _where(mask: np.ndarray) -> slice | np.ndarray:
    """The channels of a boolean ``mask`` as a slice where they are contiguous (a slice indexes a small array
    several times faster than a mask, with the same values), else the mask."""
    (index,) = np.nonzero(mask)
    if len(index) and index[-1] - index[0] + 1 == len(index):
        return slice(int(index[0]), int(index[-1]) + 1)
    return mask


def _per_channel(groups: list[tuple[slice, float]]) -> np.ndarray:
    """A vector over all channels holding each group's value (0 elsewhere)."""
    out = np.zeros(len(CHANNEL_NAMES))
    for channels, value in groups:
        out[channels] = value
    return out


class Bias:
    """A constant offset per channel, drawn once per episode: N(0, std[i]) on channel i."""

    def __init__(self, std: np.ndarray):
        self.std, self.value = std, np.zeros_like(std)

    def reset(self, rng: np.random.Generator) -> None:
        self.value = rng.standard_normal(self.std.size) * self.std

    def apply(self, x: np.ndarray, rng: np.random.Generator) -> None:
        x += self.value


class BiasDrift:
    """A slowly drifting bias per channel: first-order Gauss-Markov b_k+1 = phi b_k + std sqrt(1 - phi^2) w_k,
    phi = exp(-dt / tau), from 0 at the episode start (the offset an ECU learns at start-up is the constant
    :class:`Bias`); std[i] is the stationary std of channel i."""

    def __init__(self, std: np.ndarray, tau: float, sample_rate_hz: float):
        self.phi = math.exp(-1.0 / (tau * sample_rate_hz))
        self.mask = std > 0
        self.where = _where(self.mask)
        self.scale = std[self.mask] * math.sqrt(1.0 - self.phi * self.phi)
        self.value = np.zeros(int(self.mask.sum()))

    def reset(self, rng: np.random.Generator) -> None:
        self.value = np.zeros_like(self.value)

    def apply(self, x: np.ndarray, rng: np.random.Generator) -> None:
        self.value = self.phi * self.value + self.scale * rng.standard_normal(self.value.size)
        x[self.where] += self.value


class WhiteNoise:
    """Independent Gaussian noise N(0, std[i]) on channel i at every sample."""

    def __init__(self, std: np.ndarray):
        self.std = std

    def reset(self, rng: np.random.Generator) -> None:
        pass

    def apply(self, x: np.ndarray, rng: np.random.Generator) -> None:
        x += rng.standard_normal(self.std.size) * self.std


class Spikes:
    """Isolated one-sample spikes (a wheel-speed sensor's tooth error), Poisson with ``rate_hz`` per channel;
    a spike adds +-(size |x| + 1) in the channel's unit."""

    def __init__(self, channels: slice, rate_hz: float, size: float, sample_rate_hz: float):
        self.channels, self.size = channels, size
        self.probability = 1.0 - math.exp(-rate_hz / sample_rate_hz)
        self.n = channels.stop - channels.start

    def reset(self, rng: np.random.Generator) -> None:
        pass

    def apply(self, x: np.ndarray, rng: np.random.Generator) -> None:
        draw = rng.random(2 * self.n)
        if min(draw[: self.n].tolist()) < self.probability:  # rare: a spike on some wheel
            hit = draw[: self.n] < self.probability
            values = x[self.channels]
            sign = np.where(draw[self.n :] < 0.5, -1.0, 1.0)
            x[self.channels] = values + hit * sign * (self.size * np.abs(values) + 1.0)


class Quantize:
    """Rounding to each channel's least significant bit; channels with lsb 0 are left exact."""

    def __init__(self, lsb: np.ndarray):
        self.mask = lsb > 0
        self.where = _where(self.mask)
        self.lsb = lsb[self.mask]

    def reset(self, rng: np.random.Generator) -> None:
        pass

    def apply(self, x: np.ndarray, rng: np.random.Generator) -> None:
        steps = x[self.where] / self.lsb
        np.rint(steps, out=steps)  # what np.round does at 0 decimals (half to even), without its wrapper
        steps *= self.lsb
        x[self.where] = steps


def _derived_generator(rng: np.random.Generator) -> np.random.Generator:
    """A generator seeded from ``rng``'s current state, without drawing from ``rng`` (so that its stream, and
    every reading made from it, stays as it would be without this one)."""
    state = json.dumps(
        rng.bit_generator.state, sort_keys=True, default=lambda o: o.tolist() if hasattr(o, "tolist") else str(o)
    )
    digest = hashlib.sha256(b"vvenv.faults:" + state.encode()).digest()
    return np.random.default_rng(int.from_bytes(digest[:16], "little"))


class Faults:
    """The :class:`Fault` s of a config, applied after every other effect. Sample n of the episode (the n-th
    ``apply`` since ``reset``) has time n / sample rate. ``wheel_dropout`` writes 0, the stuck kinds write the
    channel's last reading before the fault (its first reading if the fault starts with the episode), and
    ``spike_burst`` adds +-magnitude with the per-sample probability of its rate, from a generator derived from
    the episode's (drawn at every sample of the fault, so the spikes depend on the seed and the fault only)."""

    def __init__(self, faults: tuple[Fault, ...], sample_rate_hz: float):
        self.faults = faults
        self.index = [f.channel_index for f in faults]
        # First and one-past-last sample of each fault (1e-9: times that are multiples of the period in decimal
        # land on their sample despite float rounding).
        self.window = [
            (
                math.ceil(f.start_s * sample_rate_hz - 1e-9),
                math.inf if math.isinf(f.duration_s) else math.ceil((f.start_s + f.duration_s) * sample_rate_hz - 1e-9),
            )
            for f in faults
        ]
        self.probability = [1.0 - math.exp(-f.rate_hz / sample_rate_hz) for f in faults]
        self.n = 0
        self.last: dict[int, float] = {}
        self.held: list[float | None] = [None] * len(faults)
        self.rng = np.random.default_rng(0)

    def reset(self, rng: np.random.Generator) -> None:
        self.rng = _derived_generator(rng)
        self.n = 0
        self.last, self.held = {}, [None] * len(self.faults)

    def active(self, n: int) -> list[bool]:
        """Which faults are on at sample ``n``."""
        return [lo <= n < hi for lo, hi in self.window]

    def apply(self, x: np.ndarray, rng: np.random.Generator) -> None:
        for j, (fault, i, on) in enumerate(zip(self.faults, self.index, self.active(self.n), strict=True)):
            if not on:
                self.held[j] = None
                continue
            if fault.kind == "wheel_dropout":
                x[i] = 0.0
            elif fault.kind == "spike_burst":
                draw = self.rng.random(2)
                if draw[0] < self.probability[j]:
                    x[i] += fault.magnitude if draw[1] < 0.5 else -fault.magnitude
            else:  # wheel_stuck, yaw_rate_stuck
                if self.held[j] is None:
                    self.held[j] = self.last.get(i, float(x[i]))
                x[i] = self.held[j]
        for i in self.index:
            self.last[i] = float(x[i])
        self.n += 1


class SensorModel:
    """The chain of effects of a :class:`SensorConfig`, applied in place to one sample vector:
    bias, bias drift, white noise, wheel-speed spikes, quantisation, faults (effects that are off are left
    out)."""

    def __init__(self, config: SensorConfig):
        c = config
        bias = _per_channel([(ACCEL, c.accel_bias), (GYRO, c.gyro_bias)])
        noise = _per_channel(
            [
                (ACCEL, c.accel_noise),
                (GYRO, c.gyro_noise),
                (WHEEL_SPEED, c.wheel_speed_noise),
                (STEERING, c.steering_noise),
                (TORQUE, c.torque_noise),
            ]
        )
        lsb = _per_channel(
            [(ACCEL, c.accel_lsb), (GYRO, c.gyro_lsb), (WHEEL_SPEED, c.wheel_speed_lsb), (STEERING, c.steering_lsb)]
        )
        drift = _per_channel([(ACCEL, c.accel_bias_drift), (GYRO, c.gyro_bias_drift)])
        self.effects = []
        if bias.any():
            self.effects.append(Bias(bias))
        if drift.any():
            self.effects.append(BiasDrift(drift, c.bias_drift_time, c.rate_hz))
        if noise.any():
            self.effects.append(WhiteNoise(noise))
        if c.wheel_spike_rate > 0:
            self.effects.append(Spikes(WHEEL_SPEED, c.wheel_spike_rate, c.wheel_spike_size, c.rate_hz))
        if lsb.any():
            self.effects.append(Quantize(lsb))
        if c.faults:
            self.effects.append(Faults(c.faults, c.rate_hz))
        self.gnss_position_noise, self.gnss_heading_noise = c.gnss_position_noise, c.gnss_heading_noise
        self.lever = (c.imu_x, c.imu_y, c.imu_z)
        self.misalignment_std = c.imu_misalignment
        self.misalignment = (0.0, 0.0, 0.0)  # this episode's mounting angles (roll, pitch, yaw) [rad]
        self._axes = None  # rotation body -> sensor axes (rows), None when aligned
        self._axes_rows = None  # the same as nested lists of floats
        self.rng = np.random.default_rng(0)

    def reset(self, rng: np.random.Generator) -> None:
        """Start an episode: keep ``rng`` for the per-sample draws and redraw the biases."""
        self.rng = rng
        for effect in self.effects:
            effect.reset(rng)
        if self.misalignment_std > 0:
            self.misalignment = tuple(float(a) for a in rng.normal(0.0, self.misalignment_std, 3))
            self._axes = _rotation(*self.misalignment).T
        else:
            self.misalignment, self._axes = (0.0, 0.0, 0.0), None
        self._axes_rows = None if self._axes is None else self._axes.tolist()

    def mount(self, x: np.ndarray, angular_acceleration) -> np.ndarray:
        """Move the ideal IMU channels of ``x`` (specific force and angular rate at the CG, body frame) to the
        mounted IMU, in place: f = f_cg + dw/dt x r + w x (w x r) at the lever arm r, then both vectors in the
        sensor's misaligned axes. ``angular_acceleration``: dw/dt in the body frame [rad/s^2]."""
        rx, ry, rz = self.lever
        lever, axes = rx or ry or rz, self._axes_rows
        if not (lever or axes):
            return x
        # In Python floats: the same IEEE operations as numpy's on these 3-vectors, in a fraction of the time.
        fx, fy, fz, wx, wy, wz = x[0:6].tolist()
        if lever:
            ax_, ay_, az_ = angular_acceleration
            # w x r, then w x (w x r) and dw/dt x r
            cx, cy, cz = wy * rz - wz * ry, wz * rx - wx * rz, wx * ry - wy * rx
            fx += ay_ * rz - az_ * ry + wy * cz - wz * cy
            fy += az_ * rx - ax_ * rz + wz * cx - wx * cz
            fz += ax_ * ry - ay_ * rx + wx * cy - wy * cx
        if axes:
            (a00, a01, a02), (a10, a11, a12), (a20, a21, a22) = axes
            fx, fy, fz = a00 * fx + a01 * fy + a02 * fz, a10 * fx + a11 * fy + a12 * fz, a20 * fx + a21 * fy + a22 * fz
            wx, wy, wz = a00 * wx + a01 * wy + a02 * wz, a10 * wx + a11 * wy + a12 * wz, a20 * wx + a21 * wy + a22 * wz
        x[0:6] = (fx, fy, fz, wx, wy, wz)
        return x

    def apply(self, x: np.ndarray) -> np.ndarray:
        """Apply every effect to the ideal sample ``x`` in place; returns ``x``."""
        for effect in self.effects:
            effect.apply(x, self.rng)
        return x

    def gnss(self, position, heading: float) -> tuple[np.ndarray, float]:
        """The RTK GNSS reading of the true ``position`` (x, y) [m] and ``heading`` [rad]: white noise of the
        config's std on each, from the same generator as the other channels (drawn after them)."""
        position = np.array(position, dtype=np.float64)
        if self.gnss_position_noise > 0:
            position = position + self.rng.normal(0.0, self.gnss_position_noise, 2)
        if self.gnss_heading_noise > 0:
            heading += self.rng.normal(0.0, self.gnss_heading_noise)
        return position, heading


def _rotation(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """R = Rz(yaw) Ry(pitch) Rx(roll): the sensor axes in the body frame (columns)."""
    cr, sr, cp, sp, cy, sy = (
        math.cos(roll),
        math.sin(roll),
        math.cos(pitch),
        math.sin(pitch),
        math.cos(yaw),
        math.sin(yaw),
    )
    return np.array(
        (
            (cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr),
            (sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr),
            (-sp, cp * sr, cp * cr),
        )
    )
