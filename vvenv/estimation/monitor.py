"""Sensor fault detection, masking and bias compensation for the online estimator (numpy only), and the
measurement of what they buy is `train.fault_costs.fault_nrms_table`.

``SensorMonitor`` checks the wheel-speed and yaw-rate channels sample by sample, causally, against each other
and against physics, replaces a faulty reading by what the healthy sensors say it should read, and reports
what it saw. ``BiasEstimator`` learns the accelerometer and gyro offsets where the true values are known (at
standstill, in straight driving). ``OnlineEstimator(..., monitor=True, bias_compensation=True)`` runs them in
front of the features; both are off by default, and then the estimator is bit for bit what it was.

The wheel model. Wheel i (side s_i = +1 left, -1 right, on an axle of track T) rolls at the speed of its
contact point along its heading; with the tire's effective radius R and its (slowly learnt) relative scale
c_i (radius tolerance, pressure, steady slip), its circumferential speed u_i = R w_i is

    rear:   u_i = c_i (v_x - s_i (T_r / 2) r)
    front:  u_i = c_i (v_x / cos(delta) - s_i (T_f / 2) r cos(delta))

(front: the kinematic lateral velocity v_y + l_f r = v_x tan(delta) of a steered axle without slip angle;
exact at low speed where delta is large, and within ~0.2 % at speed where delta is a few degrees). Each wheel
thus gives an estimate v_i of v_x; four healthy wheels agree to within slip, noise and the model's error, and
the rear (unsteered) axle gives the yaw rate r_w = (u_rr / c_rr - u_rl / c_rl) / T_r.

Thresholds (``MonitorThresholds``) each have a physical reason, stated with them.
"""

from __future__ import annotations

import math
import statistics
from collections import deque
from dataclasses import dataclass, fields

import numpy as np

from vvenv.errors import InvalidParameterError
from vvenv.estimation.vehicle import EstimatorVehicle
from vvenv.simulator.vehicles import WHEEL_SIDE, WHEELS

WHEEL_CHANNELS = tuple(f"omega_{w}" for w in WHEELS)
YAW_CHANNEL = "yaw_rate"
PARTNER = (1, 0, 3, 2)  # the other wheel of the same axle
FRONT = (True, True, False, False)
STRAIGHT_SPEED = 5.0  # [m/s]: straight driving counts above this (below, the steering is the driver's parking)
CALIBRATION_AX = 1.0  # [m/s^2]: the wheel scales are learnt below this |a_x| (drive and brake slip < ~0.5 %)
CALIBRATION_DELTA = 0.05  # [rad]: ... and this road-wheel angle (the front wheels' cos(delta) model within 0.1 %)
# What the monitor reports a channel as (``OnlineEstimator.status["active"]``).
DETECTED_KINDS = {
    "dropout": "a wheel speed reads 0 while the other wheels say the car moves",
    "stuck": "a reading frozen (bit for bit the same value) while the other sensors change",
    "spikes": "a burst of one-sample jumps beyond a wheel's physical acceleration",
    "implausible": "a wheel speed disagreeing with the others beyond slip and geometry, not 0 nor frozen",
}


@dataclass(frozen=True)
class MonitorThresholds:
    """The monitor's thresholds, with their reasons (defaults for a passenger car with ABS sensors at 100 Hz).

    Attributes:
        residual_abs [m/s], residual_rel [-]: a wheel's v_i may differ from its axle partner's v and from the
            other axle's mean v (each a v_ref) by residual_abs + residual_rel |v_ref|; a wheel beyond it from
            both fails the check (slip moves an axle's two wheels together, a sensor fault one wheel). 0.15:
            beyond the slip a healthy wheel reaches under ABS (about -0.08 to -0.2 in a lock-up cycle) and
            traction control (+0.05 plus its reaction), and beyond the geometric model's error; 0.5 m/s: 25 std
            of the wheel-speed noise (0.05 rad/s x 0.4 m) and above the wheels' disagreement at walking pace (a
            1 rad/s tooth spike at standstill is 0.4 m/s). Measured on 35 recorded Table 2 episodes (every
            manoeuvre, dry to ice, 0-130 km/h, default sensors): healthy wheels stay within 0.35 of the tolerance
            at the 99.9th percentile (parking steer at full lock the most), and only tooth spikes come near it.
        jump_accel [m/s^2]: a wheel's residual against the median of the other three, v_i - median(v_j), may
            change by at most jump_accel / rate per sample: 100 m/s^2 (10 g) of circumferential acceleration of
            a wheel against the car. A rolling wheel follows the car; tire forces of mu F_z ~ 1 g and the drive
            torque spin a free wheel up at ~10-40 m/s^2 at its circumference, a lock-up under full brake pressure
            decelerates it faster (up to a few 100 m/s^2) but is flagged by ``residual_rel`` anyway. A 10 rad/s
            spike on a 0.4 m tire is a 400 m/s^2 jump. On the 35 recorded episodes the largest jump of a healthy
            wheel (tooth spikes left out) is 45 m/s^2 (wet, 130 km/h), and 10-25 m/s^2 in most.
        spike_samples: a reading that fails a check (jump or residual) and comes back within this many samples
            is a spike; 2 (the tooth errors of ABS sensors are one-sample events); a jump that lasts longer is a
            new level, which the residual check judges.
        burst_count, burst_window_s [s]: this many spikes within the window on one wheel is a ``spikes`` fault:
            3 in 1 s. Isolated spikes of a healthy sensor come at ~0.02/s (``SensorConfig.wheel_spike_rate``,
            paper Fig. 8), so 3 within 1 s happen with a Poisson probability of ~1e-6 per second; they are masked
            sample by sample but not reported as a fault.
        persist_s [s]: a residual beyond tolerance for this long is a fault (``dropout`` or ``implausible``):
            0.2 s, longer than a wheel's lock-up in an ABS cycle (the ABS releases within ~0.1 s; cycles at
            4-10 Hz) and than a kerb strike; each such sample is masked at once anyway.
        stuck_s [s]: a reading frozen bit for bit for this long while the other channels change is ``stuck``:
            0.25 s. A live sensor's reading has white noise (0.05 rad/s wheel, 0.002 rad/s gyro) across several
            quantisation steps (0.02 rad/s, 0.0005 rad/s): two equal consecutive readings happen with probability
            ~0.1, 25 in a row ~1e-23. A car at rest with noise-free signals reads exact zeros on every channel:
            ``others_active_share`` keeps that from counting.
        others_active_share [-]: the frozen wheel counts as stuck only if the other wheels' mean changed in at
            least this share of the frozen samples (0.5).
        zero_speed [m/s]: a masked wheel reading |u_i| below this is a ``dropout`` (0.05 m/s: 1/8 of a 1 rad/s
            spike on a 0.4 m tire, below an ABS sensor's lowest speed, ~0.1 m/s).
        recover_s [s]: a reported fault clears after this long of readings that pass every check (a spike
            restarts the count): 1 s (five times ``persist_s``, so an intermittent fault stays reported).
        yaw_tol [rad/s]: a frozen yaw rate is ``stuck`` once it differs from the wheel-speed yaw rate r_w (low
            passed) by more than this, and a reported one clears once they agree within it: 0.05 rad/s (3 deg/s),
            above r_w's error: its noise after the low pass (~0.005 rad/s), load transfer and slip differences on
            the rear axle (~0.01-0.02 rad/s at 4 m/s^2), the relative radius error left after calibration (~0.1 %
            of v over T_r: ~0.01 rad/s at 100 km/h). Measured on healthy sensors (pickup truck, 50 km/h): |r_w - r|
            <= 0.036 rad/s through a double lane change, 0.050 rad/s for a moment at the ramp of a 4 m/s^2 step
            steer (tire relaxation), 0.02 rad/s in its steady state.
        ay_tol [m/s^2]: ... or once a_y - v r differs from 0 by more than this: 1.5 m/s^2 (a_y - v r is dv_y/dt,
            which stays within ~1 m/s^2 outside limit handling, plus the accelerometer's bias and noise).
        calibration_speed [m/s], calibration_s [s]: the wheels' relative scales c_i are learnt by a first-order
            average (time constant calibration_s, 1/n weights at first) while all channels are healthy, v > 5 m/s
            (the noise 0.02 m/s is then 0.4 % of v per sample, ~0.03 % after 2 s), |a_x| < 1 m/s^2 (little
            drive or brake slip) and |delta| < 0.05 rad.
        yaw_filter_s [s]: time constant of r_w's low pass (0.03 s: r_w's noise of ~0.02 rad/s per sample
            down to ~0.006 rad/s at a lag below the yaw dynamics' ~0.1-0.3 s).
    """

    residual_abs: float = 0.5
    residual_rel: float = 0.15
    jump_accel: float = 100.0
    spike_samples: int = 2
    burst_count: int = 3
    burst_window_s: float = 1.0
    persist_s: float = 0.2
    stuck_s: float = 0.25
    others_active_share: float = 0.5
    zero_speed: float = 0.05
    recover_s: float = 1.0
    yaw_tol: float = 0.05
    ay_tol: float = 1.5
    calibration_speed: float = 5.0
    calibration_s: float = 2.0
    yaw_filter_s: float = 0.03

    def __post_init__(self):
        for f in fields(self):
            value = getattr(self, f.name)
            if not (math.isfinite(value) and value > 0):
                raise InvalidParameterError(f"monitor threshold {f.name} must be finite and > 0, got {value}")


class _Channel:
    """Book-keeping of one monitored channel."""

    def __init__(self):
        self.fault: str | None = None  # the reported fault kind
        self.detections = 0
        self.first_detection_s: float | None = None
        self.masked = 0
        self.isolated_spikes = 0
        self.ok_run = 0
        self.frozen_run = 0
        self.others_active = 0
        self.cons_run = 0
        self.jump_run = 0
        self.out_run = 0
        self.e_good: float | None = None
        self.spikes: deque[int] = deque()


class SensorMonitor:
    """Causal fault detection and masking of the four wheel speeds and the yaw rate.

    ``step(ax, ay, r, r_raw, swa, omega)`` returns the yaw rate and wheel speeds to use (the inputs, or
    replacements where a channel is faulty); ``status`` what it saw. ``r`` is the (bias-compensated) yaw rate
    the geometry uses, ``r_raw`` the reading as it came (its bits tell whether it is frozen).

    Detection per wheel: a residual beyond tolerance for ``persist_s`` (``dropout`` if it reads ~0, else
    ``implausible``), a frozen reading for ``stuck_s`` while the others change (``stuck``, or ``dropout`` at 0),
    ``burst_count`` spikes within ``burst_window_s`` (``spikes``). Yaw rate: frozen for ``stuck_s`` while the
    wheel-speed yaw rate or a_y - v r says the car's yaw motion is another (``stuck``).

    Masking: a wheel is replaced while it is reported faulty and on every sample that fails a check (a spike,
    a residual beyond tolerance) before that: by its axle partner's v estimate (the partner shares its drive
    slip and steering), else the mean of the healthy others, mapped back through the wheel model with its
    own c_i; a stuck yaw rate by the wheel-speed yaw rate (rear axle, else front axle, else a_y / v).
    """

    def __init__(self, vehicle, rate_hz: float, thresholds: MonitorThresholds | None = None):
        v = EstimatorVehicle.load(vehicle)
        self.th = th = thresholds or MonitorThresholds()
        self.radius = v.tire_radius
        self.half_track = np.array([0.5 * v.track_front] * 2 + [0.5 * v.track_rear] * 2)
        self.ratio = v.steering_ratio
        self.side = np.array(WHEEL_SIDE)
        self.dt = 1.0 / rate_hz
        self.jump = th.jump_accel * self.dt  # [m/s per sample]
        self.n_persist = max(1, round(th.persist_s * rate_hz))
        self.n_stuck = max(2, round(th.stuck_s * rate_hz))
        self.n_recover = max(1, round(th.recover_s * rate_hz))
        self.n_burst_window = max(1, round(th.burst_window_s * rate_hz))
        self.a_cal = self.dt / th.calibration_s
        self.a_yaw = self.dt / (th.yaw_filter_s + self.dt)
        self.reset()

    def reset(self) -> None:
        self.k = 0
        self.wheels = [_Channel() for _ in WHEELS]
        self.yaw = _Channel()
        self.scale = np.ones(4)  # the wheels' relative scales c_i
        self.n_cal = 0
        self.prev_omega: np.ndarray | None = None
        self.prev_r_raw: float | None = None
        self.prev_out = np.zeros(4)
        self.r_wheel: float | None = None  # low-passed wheel-speed yaw rate [rad/s]
        self.r_wheel_raw = 0.0
        self.events: list[tuple[float, str, str, str]] = []  # (time, channel, kind, "detected" | "cleared")

    # ------------------------------------------------------------------ wheel model
    def _v_of(self, u: np.ndarray, r: float, cos_d: float) -> np.ndarray:
        """v_x per wheel from the circumferential speeds u = R w (module docstring's model, inverted)."""
        base = u / self.scale + self.side * self.half_track * r * np.where(FRONT, cos_d, 1.0)
        return np.where(FRONT, cos_d * base, base)

    def _u_of(self, i: int, vx: float, r: float, cos_d: float) -> float:
        """The circumferential speed wheel i reads at v_x ``vx`` (the model)."""
        if FRONT[i]:
            return self.scale[i] * (vx / cos_d - self.side[i] * self.half_track[i] * r * cos_d)
        return self.scale[i] * (vx - self.side[i] * self.half_track[i] * r)

    def _disagrees(self, i: int, v: np.ndarray) -> bool:
        """Wheel i's v_i is beyond tolerance from its axle partner's and from the other axle's (mean of its
        healthy wheels): a sensor fault is one wheel's, while slip (drive, brake, an axle sliding on ice at full
        lock) moves both wheels of an axle together and the other axle stays put."""
        th = self.th
        partner = PARTNER[i]
        axle = (2, 3) if i < 2 else (0, 1)
        refs = []
        if not self.wheels[partner].fault:
            refs.append(v[partner])
        other = [v[j] for j in axle if not self.wheels[j].fault]
        if other:
            refs.append(sum(other) / len(other))
        return bool(refs) and all(abs(v[i] - ref) > th.residual_abs + th.residual_rel * abs(ref) for ref in refs)

    # ------------------------------------------------------------------ reporting
    @property
    def time(self) -> float:
        return self.k * self.dt

    def _declare(self, name: str, ch: _Channel, kind: str) -> None:
        if ch.fault is not None:
            return
        ch.fault, ch.ok_run = kind, 0
        ch.detections += 1
        if ch.first_detection_s is None:
            ch.first_detection_s = self.time
        self.events.append((self.time, name, kind, "detected"))

    def _recover(self, name: str, ch: _Channel, clean: bool) -> None:
        if ch.fault is None:
            return
        ch.ok_run = ch.ok_run + 1 if clean else 0
        if ch.ok_run >= self.n_recover:
            self.events.append((self.time, name, ch.fault, "cleared"))
            ch.fault, ch.ok_run = None, 0

    @property
    def active(self) -> dict[str, str]:
        """The channels reported faulty now -> their kind."""
        out = {n: ch.fault for n, ch in zip(WHEEL_CHANNELS, self.wheels, strict=True) if ch.fault}
        if self.yaw.fault:
            out[YAW_CHANNEL] = self.yaw.fault
        return out

    @property
    def status(self) -> dict:
        """What the monitor saw: ``active`` (channel -> kind now), per channel the number of ``detections``,
        the ``first_detection_s`` [s from the episode start], the ``masked_samples`` and the masked
        ``isolated_spikes``; the ``events`` (time [s], channel, kind, "detected" / "cleared") and the wheels'
        learnt relative scales ``wheel_scale``."""
        channels = dict(zip(WHEEL_CHANNELS, self.wheels, strict=True)) | {YAW_CHANNEL: self.yaw}
        return {
            "time_s": self.time,
            "active": self.active,
            "detections": {n: ch.detections for n, ch in channels.items() if ch.detections},
            "first_detection_s": {n: ch.first_detection_s for n, ch in channels.items() if ch.detections},
            "masked_samples": {n: ch.masked for n, ch in channels.items() if ch.masked},
            "isolated_spikes": {n: ch.isolated_spikes for n, ch in channels.items() if ch.isolated_spikes},
            "events": list(self.events),
            "wheel_scale": dict(zip(WHEEL_CHANNELS, (float(c) for c in self.scale), strict=True)),
        }

    # ------------------------------------------------------------------ the step
    def step(self, ax: float, ay: float, r: float, r_raw: float, swa: float, omega) -> tuple[float, np.ndarray]:
        """The yaw rate [rad/s] and wheel speeds [rad/s] (a new array) to feed the estimator for this sample."""
        th = self.th
        w = np.array(omega, dtype=np.float64)
        delta = swa / self.ratio
        cos_d = max(math.cos(delta), 0.3)  # road-wheel angles stay below 45 deg; 0.3 only guards the division
        r_geom = self.r_wheel if (self.yaw.fault and self.r_wheel is not None) else r
        u = self.radius * w
        v = self._v_of(u, r_geom, cos_d).tolist()
        changed = None if self.prev_omega is None else (w != self.prev_omega).tolist()
        masked = [False] * 4
        for i, ch in enumerate(self.wheels):
            name = WHEEL_CHANNELS[i]
            others = [j for j in range(4) if j != i and not self.wheels[j].fault]
            cons = jump = False
            if others:
                ref = statistics.median([v[j] for j in others])
                e = v[i] - ref
                cons = self._disagrees(i, v)
                if ch.e_good is not None and abs(e - ch.e_good) > self.jump:
                    ch.jump_run += 1
                    jump = ch.jump_run <= th.spike_samples
                    if not jump:  # a step, not a spike: a new level (the residual check judges it)
                        ch.jump_run = 0
                else:
                    ch.jump_run = 0
                if not jump:
                    ch.e_good = e
            if cons or jump:
                ch.out_run += 1
            else:
                if 0 < ch.out_run <= th.spike_samples:  # a short outlier that came back: a spike
                    ch.spikes.append(self.k)
                    ch.isolated_spikes += 1
                ch.out_run = 0
            ch.cons_run = ch.cons_run + 1 if cons else 0
            while ch.spikes and ch.spikes[0] <= self.k - self.n_burst_window:
                ch.spikes.popleft()
            if changed is not None and not changed[i]:
                ch.frozen_run += 1
                ch.others_active += any(changed[j] for j in range(4) if j != i)
            else:
                ch.frozen_run = ch.others_active = 0
            zero = abs(u[i]) < th.zero_speed
            if ch.cons_run >= self.n_persist:
                self._declare(name, ch, "dropout" if zero else "implausible")
            if ch.frozen_run >= self.n_stuck and ch.others_active >= th.others_active_share * ch.frozen_run:
                self._declare(name, ch, "dropout" if zero else "stuck")
            if len(ch.spikes) >= th.burst_count:
                ch.isolated_spikes -= len(ch.spikes)  # not isolated: a burst
                ch.spikes.clear()
                self._declare(name, ch, "spikes")
            self._recover(name, ch, clean=not (cons or jump or ch.frozen_run >= self.n_stuck // 2))
            masked[i] = bool(ch.fault) or cons or jump
        out = w.copy()
        for i in range(4):
            if not masked[i]:
                continue
            self.wheels[i].masked += 1
            p = PARTNER[i]
            healthy = [j for j in range(4) if not masked[j]]
            if p in healthy:
                vx = v[p]
            elif healthy:
                vx = sum(v[j] for j in healthy) / len(healthy)
            else:
                out[i] = self.prev_out[i]  # nothing to go by: hold
                continue
            out[i] = self._u_of(i, vx, r_geom, cos_d) / self.radius
        self._calibrate(u, w, ax, r_geom, delta, cos_d, masked)
        r_out = self._yaw(ay, r, r_raw, out, cos_d)
        self.prev_omega, self.prev_r_raw, self.prev_out = w, r_raw, out
        self.k += 1
        return r_out, out

    def _calibrate(self, u, w, ax, r, delta, cos_d, masked) -> None:
        th = self.th
        if any(masked) or self.yaw.fault or abs(ax) > CALIBRATION_AX or abs(delta) > CALIBRATION_DELTA:
            return
        base = u + self.side * self.half_track * r * np.where(FRONT, cos_d, 1.0)
        v0 = float(np.mean(np.where(FRONT, cos_d * base, base)))  # v_x of the uncalibrated wheels
        if v0 < th.calibration_speed:
            return
        model = np.array([self._u_of(i, v0, r, cos_d) / self.scale[i] for i in range(4)])  # at c_i = 1
        self.n_cal += 1
        a = max(1.0 / self.n_cal, self.a_cal)
        self.scale = self.scale + a * (u / model - self.scale)

    def _yaw(self, ay: float, r: float, r_raw: float, w_out: np.ndarray, cos_d: float) -> float:
        """Wheel-speed yaw rate, the gyro's check, and the yaw rate to use."""
        th = self.th
        u = self.radius * w_out / self.scale
        vx = 0.25 * float(u.sum())
        healthy = [not ch.fault for ch in self.wheels]
        if healthy[2] and healthy[3]:
            rw = (u[3] - u[2]) / (2.0 * self.half_track[2])
        elif healthy[0] and healthy[1]:
            rw = (u[1] - u[0]) / (2.0 * self.half_track[0] * cos_d)
        elif vx > th.calibration_speed:  # a fault on each axle: steady-state a_y = v r
            rw = ay / vx
        else:
            rw = r
        self.r_wheel_raw = rw
        self.r_wheel = rw if self.r_wheel is None else self.r_wheel + self.a_yaw * (rw - self.r_wheel)
        ch = self.yaw
        frozen = self.prev_r_raw is not None and r_raw == self.prev_r_raw
        ch.frozen_run = ch.frozen_run + 1 if frozen else 0
        evidence = abs(self.r_wheel - r) > th.yaw_tol or abs(ay - vx * r) > th.ay_tol
        if ch.frozen_run >= self.n_stuck and evidence:
            self._declare(YAW_CHANNEL, ch, "stuck")
        live = ch.frozen_run < self.n_stuck // 2  # a live gyro repeats a reading now and then (p ~ 0.07)
        self._recover(YAW_CHANNEL, ch, clean=live and abs(self.r_wheel - r) <= th.yaw_tol)
        if ch.fault:
            ch.masked += 1
            return float(self.r_wheel)
        return r


class BiasEstimator:
    """Online accelerometer and gyro bias where the truth is known, by a slow first-order average (1/n
    weights at first, then the time constant), subtracted from the inputs.

    - At standstill (the median wheel circumferential speed below ``still_speed`` for ``still_s``): the true
      yaw rate is 0 and, on a level road, the true a_y is 0 (a road's crossfall theta reads g sin(theta):
      2 % reads 0.2 m/s^2 and is taken for a bias); a_x reads g sin(grade) on a grade, so a_x is learnt only
      with ``flat_road``.
    - Driving straight (v > 5 m/s and the road-wheel angle within ``straight_delta`` for ``straight_s``): the
      true yaw rate averages to 0 (the heading on a straight road does not drift: its mean r over T is
      (psi(T) - psi(0)) / T), and so does a_y = dv_y/dt + v r; a_x (``flat_road`` only) averages to dv_x/dt,
      taken from the wheel speeds over the same ``straight_s``.

    What it removes is every constant offset of these channels: the sensor's bias and its slow drift, and the
    gravity that a mounting misalignment leaks into a_y (g sin(roll error): 0.17 m/s^2 per degree).

    Attributes:
        still_speed [m/s]: 0.1 (below an ABS sensor's lowest speed; the median keeps a 1 rad/s tooth spike or a
            dropped wheel from deciding). still_s [s]: 1.0 (the body's pitch and roll settle after the stop).
        straight_delta [rad]: 0.01 road-wheel angle (0.6 deg, the size of a driver's corrections on a straight:
            their yaw rate, below ~0.01 rad/s at 50 km/h, averages out; a curve of 500 m radius needs
            L / 500 m ~ 0.006 rad, so gentle curves count as straight and bias the yaw-rate estimate by v / R:
            0.03 rad/s at 50 km/h: keep such roads in mind).
        straight_s [s]: 0.5 (the yaw response settles in 0.1-0.3 s).
        still_tau, straight_tau [s]: time constants of the averages, 2 s at standstill (the truth is exactly
            known: noise 0.002 rad/s averages to ~1e-4 rad/s) and 20 s driving (averages the driver's
            corrections, periods of a few seconds).
    """

    def __init__(
        self,
        vehicle,
        rate_hz: float,
        flat_road: bool = False,
        still_speed: float = 0.1,
        still_s: float = 1.0,
        straight_delta: float = 0.01,
        straight_s: float = 0.5,
        still_tau: float = 2.0,
        straight_tau: float = 20.0,
    ):
        v = EstimatorVehicle.load(vehicle)
        self.radius, self.ratio = v.tire_radius, v.steering_ratio
        self.dt = 1.0 / rate_hz
        self.flat_road = flat_road
        self.still_speed, self.straight_delta = still_speed, straight_delta
        self.n_still, self.n_straight = round(still_s * rate_hz), round(straight_s * rate_hz)
        self.a_still, self.a_straight = self.dt / still_tau, self.dt / straight_tau
        self.reset()

    def reset(self) -> None:
        self.value = np.zeros(3)  # (a_x, a_y, r) biases [m/s^2, m/s^2, rad/s]
        self.n = 0
        self.still_run = self.straight_run = 0
        self.speeds: deque[float] = deque(maxlen=self.n_straight + 1)
        self.samples = {"standstill": 0, "straight": 0}

    def update(self, ax: float, ay: float, r: float, swa: float, omega, hold: bool = False) -> None:
        """Learn from this sample's raw readings (``hold``: a channel is reported faulty, learn nothing)."""
        u = sorted(self.radius * float(w) for w in omega)
        speed = sorted(abs(x) for x in u)
        speed = 0.5 * (speed[1] + speed[2])
        self.speeds.append(0.5 * (u[1] + u[2]))  # the median
        self.still_run = self.still_run + 1 if speed < self.still_speed else 0
        straight = speed > STRAIGHT_SPEED and abs(swa / self.ratio) < self.straight_delta
        self.straight_run = self.straight_run + 1 if straight else 0
        if hold:
            return
        target = np.array((ax, ay, r))
        if self.still_run > self.n_still:
            mode, a = "standstill", self.a_still
        elif self.straight_run > self.n_straight and len(self.speeds) > self.n_straight:
            mode, a = "straight", self.a_straight
            target[0] -= (self.speeds[-1] - self.speeds[0]) / (self.n_straight * self.dt)
        else:
            return
        self.samples[mode] += 1
        self.n += 1
        a = max(1.0 / self.n, a)
        learn = np.array((self.flat_road, True, True))
        self.value = np.where(learn, self.value + a * (target - self.value), self.value)

    @property
    def status(self) -> dict:
        return {
            "ax": float(self.value[0]),
            "ay": float(self.value[1]),
            "yaw_rate": float(self.value[2]),
            "samples": dict(self.samples),
        }
