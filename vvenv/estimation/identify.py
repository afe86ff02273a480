"""The car's axle cornering stiffness, identified while it drives, and the lateral velocity it implies.

A vehicle team adopting the estimator on a new car rarely knows its axle cornering stiffness C_f, C_r
[N/rad]; the lateral velocity a car shows depends on it (the rear axle's slip is F_yr / C_r), and no sensor
carries it. This module identifies both from the signals the estimator already has (IMU, steering, the vx
estimate; never vy), online, and turns the rear one into a lateral velocity.

The physics (the single-track model; Gillespie, *Fundamentals of Vehicle Dynamics*, ch. 6; Rajamani,
*Vehicle Dynamics and Control*, ch. 2), with a_y the lateral specific force at the CG, r the yaw rate, delta
the road-wheel angle (steering-wheel angle / steering ratio) and vx the forward speed:

    axle forces from the force and moment balance:  F_yf = (l_r m a_y + I_z dr/dt) / L,
                                                   F_yr = (l_f m a_y - I_z dr/dt) / L            (1)
    the rear axle's velocity:                      vy = l_r r - vx F_yr / C_r                    (2)
    the front axle's velocity:                     vy = vx delta - l_f r - vx F_yf / C_f          (3)
    the body's kinematics:                         dvy/dt = a_y - r vx                           (4)

(2) and (3) give vy if C is known; (4) gives vy's changes without any tire model. Identification: pass (4)
through a leaky integrator and (2), (3) through the matching high-pass H(s) = s / (s + w_c): both sides then
measure the same high-passed vy, and the unknown vy itself drops out (and with it the accelerometer's slow
bias and the start value):

    LI[a_y - r vx] - HP[l_r r] = theta_r * (-HP[vx F_yr]),            theta_r = 1 / C_r           (5)
    LI[a_y - r vx] - HP[vx delta - l_f r] = theta_f * (-HP[vx F_yf]),   theta_f = 1 / C_f           (6)

Each is a linear regression y = theta phi (with the roll term below: y = h . (1/C_r, 1/C_f, g k)), solved
jointly by recursive least squares with exponential forgetting (Ljung, *System Identification*, 2nd ed.,
section 11.2, ``_JointRLS``): the covariance grows by 1 / ``forgetting`` per update, never beyond the prior,
and every update shrinks it. The update is frozen
(theta and its covariance held) while the excitation is poor: vx below ``IDENTIFY_MIN_SPEED`` or |phi| theta
(the slip velocity term the update would explain) below ``MIN_EXCITATION``. Updates are taken at 10 Hz
(every ``DECIMATION``-th sample): the high-passed signals are smooth at 100 Hz, and neighbouring samples would
count the same information ten times (an over-confident sigma).

What is identified is the stiffness the single-track formula (2) needs to explain the measured signals:
compliance steer included (the effective axle stiffness, ``vvenv.simulator.analysis.effective_axle_stiffness``)
and, in hard driving, the secant stiffness of the saturating tires (lower than the small-slip value).

The accelerometer rolls with the body, outward in a turn, so it reads g sin(phi) more than the body's lateral
acceleration, phi = k a_y with k the roll gradient: (4) integrates g k a_y too. Uncorrected, this 6-10 % of
a_y biased the identified C_r 15-25 % high on the training fleet's dry tests. So the regressions carry a third
parameter, the roll term g k, with the regressor LI[a_y] (y = theta phi + g k LI[a_y]): identified with the
stiffness (its prior 5 deg/g +- 0.05 g k, Gillespie's 3-7 deg/g of passenger cars inside), or held at the
vehicle parameters' ``roll_gradient_deg_per_g``. Measured by batch least squares on the training fleet's dry
tests: g k within 0.01-0.03 of the simulator's (0.07-0.12); on the Ferrari 250 LM of tests/fixtures/real
0.011 (about 0.6 deg/g: a stiff race car, or an accelerometer the INS already levels).

The lateral velocity from it (``PhysicsVy``): a first-order complementary filter of (2) (right at low
frequency, but a quasi-static tire) and (4) (right in transients, drifts with the accelerometer's bias):

    vy_k = a (vy_{k-1} + dt (a_y (1 - g k) - r vx)) + (1 - a) (l_r r - vx F_yr / C_r),   a = exp(-2 pi f_c dt)  (7)

Scalar maths per sample (a few microseconds in Python); numpy only for ``PhysicsSigma`` on arrays.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from vvenv.errors import InvalidParameterError
from vvenv.estimation.vehicle import EstimatorVehicle, G

START_REL_STD = 0.5  # prior std of theta = 1/C relative to its start value [-]: a factor ~2 either way
IDENTIFY_CUTOFF_HZ = 0.1  # [Hz]: w_c of (5)/(6): a 1.6 s memory, long against tire lag, short against bias drift
IDENTIFY_MIN_SPEED = 5.0  # [m/s]: below it the slip terms vx F / C vanish against noise (parking)
MIN_EXCITATION = 0.01  # [m/s]: |phi| theta_start below this carries no information (straight driving)
# Noise of the regression (5) [m/s]: a 0.05 m/s^2 accelerometer bias integrated over the 1.6 s memory of the
# leaky integrator gives 0.08 m/s; tire lag and roll add about as much. 0.1 m/s, stated, not fitted.
REGRESSION_STD = 0.1
FORGETTING = 0.999  # per update at 10 Hz: a memory of ~1000 updates = 100 s of exciting driving
DECIMATION = 10  # one update per 10 samples (10 Hz at 100 Hz)
MIN_UPDATES = 100  # ``vvenv identify`` refuses fewer updates (10 s of exciting driving): nothing identified
ROLL_GRADIENT = math.radians(5.0) / G  # [rad per m/s^2]: 5 deg/g, a typical passenger car's body roll
PHYSICS_CUTOFF_HZ = 0.5  # [Hz]: f_c of (7); of 0.2-5 Hz the least vy RMSE on Table 2 (the training campaign)


@dataclass(frozen=True)
class Stiffness:
    """Axle cornering stiffness estimates [N/rad] with their standard deviations [N/rad], the roll term
    ``roll`` = g k [-] (k the roll gradient, module docstring) with its std, the number of identification
    updates and the ``source``: "given" (the vehicle parameters' values, held or, with a std given, adapted
    from there) or "identified"."""

    front: float
    rear: float
    front_std: float
    rear_std: float
    updates: int = 0
    source: str = "identified"
    roll: float = G * ROLL_GRADIENT
    roll_std: float = 0.0


class _JointRLS:
    """theta = (1/C_r, 1/C_f, g k) of the two regressions y = h . theta (Eqs. (5), (6) with the roll term) by
    recursive least squares with forgetting (Ljung, *System Identification*, 2nd ed., section 11.2), in the
    covariance form: P in units of the regression's noise variance, whose forgotten mean of squared residuals
    s^2 (from ``noise_std``^2) gives var(theta_i) = P_ii s^2 (Ljung eq. 11.50). Forgetting never loosens a
    parameter beyond its prior; a parameter with prior std 0 is held (given)."""

    def __init__(self, theta0: tuple, std0: tuple, noise_std: float, forgetting: float):
        self.theta0, self.noise0 = tuple(theta0), noise_std * noise_std
        self.p0 = tuple(sd * sd / self.noise0 for sd in std0)  # the prior (diagonal) as P
        self.forgetting = forgetting
        self.grow = 1.0 / math.sqrt(forgetting)
        self.reset()

    def reset(self) -> None:
        n = len(self.theta0)
        self.theta = list(self.theta0)
        self.p = [[self.p0[i] if i == j else 0.0 for j in range(n)] for i in range(n)]
        self.noise, self.updates = self.noise0, 0

    def var(self, i: int) -> float:
        """var(theta_i)."""
        return self.p[i][i] * self.noise

    def snapshot(self) -> tuple:
        """The state (theta, P, noise, updates), to go back to with ``restore``."""
        return list(self.theta), [list(row) for row in self.p], self.noise, self.updates

    def restore(self, state: tuple) -> None:
        theta, p, self.noise, self.updates = state
        self.theta, self.p = list(theta), [list(row) for row in p]

    def update(self, y: float, h: tuple) -> None:
        lam, n, p = self.forgetting, len(self.theta), self.p
        # forgetting, P / lambda, parameter by parameter as D P D (D diagonal: P stays positive semi-definite);
        # a parameter whose variance would grow beyond its prior is not forgotten (d = 1)
        d = [self.grow if p[i][i] / lam <= self.p0[i] else 1.0 for i in range(n)]
        for i in range(n):
            for j in range(n):
                p[i][j] = p[i][j] * d[i] * d[j]
        ph = [sum(p[i][j] * h[j] for j in range(n)) for i in range(n)]
        denominator = sum(h[i] * ph[i] for i in range(n)) + 1.0
        residual = y - sum(h[i] * self.theta[i] for i in range(n))
        for i in range(n):
            self.theta[i] += ph[i] / denominator * residual
        for i in range(n):
            for j in range(n):
                p[i][j] -= ph[i] * ph[j] / denominator
        self.noise = lam * self.noise + (1.0 - lam) * residual * residual
        self.updates += 1


ROLL_STD = 0.05  # prior std of the roll term g k [-]: 0-10 deg/g of body roll within 1 std of 5 deg/g
# The identification is held while a channel it needs is faulty (``IdentificationGuard``), its filters (5)/(6) start
# afresh after it, and it is held for SETTLE_S more: what else the fault polluted, the estimator's past inputs
# (its history reaches 0.4 s back: q = 8 samples x 5 at 100 Hz) and its 10 Hz input filter (~0.05 s), is gone by then.
# (Held for three time constants of (5)/(6) instead, 4.8 s, without the fresh start, the lap of
# tests/test_physics_estimator.py's fault test ends 2-3x further from its clean run: a step of vx F_y leaves 5 %.)
SETTLE_S = 0.5  # [s]
ROLLBACK_S = 1.0  # [s]: a fault detected late (a stuck channel) sends the identification back this far
DROPOUT_SHARE = 0.1  # a wheel below this share of the car's speed, while it drives above ...
DROPOUT_SPEED = 5.0  # [m/s]: ... this, is dropped out or locked: no slip-free vx from it
MAX_DECELERATION = 15.0  # [m/s^2]: 1.5 g, beyond any tire: the car's speed falls no faster (all wheels at 0)
STUCK_S = 0.5  # [s]: a yaw rate that has not changed for this long while ...
STUCK_STEER = 0.1  # [rad]: ... the steering wheel moved by this much is stuck (a CAN value is held ~10-50 ms)
FROZEN_S = 0.2  # [s]: no input changed for this long while the car drives: the bus stopped (CAN frames: 10-20 ms)
CORNERING_SPEED = 5.0  # [m/s] and
CORNERING_AY = 2.0  # [m/s^2]: samples where r vx ~ a_y holds (steady cornering; a 0.5 m/s^2 bias is small)
CONSISTENT_RATIO = (1 / 3, 3.0)  # r vx / a_y: 1 in steady cornering (the real sedan: 0.58-0.89); deg/s: 57, flipped: -1
SIGN_YAW_RATE = 0.1  # [rad/s]: a yaw rate whose sign the steering must share (at speed, steering > STUCK_STEER)
CONSISTENCY_S = 1.0  # [s] of net contradicting samples before a channel's unit or sign is reported wrong


def trusted_snapshots(rate_hz: float) -> int:
    """How many RLS snapshots (one per update slot) cover ``ROLLBACK_S`` at ``rate_hz``, the oldest included."""
    return round(ROLLBACK_S * rate_hz / DECIMATION) + 1


class IdentificationGuard:
    """Which samples the stiffness identification must not learn from, beyond the plausibility gate; the checks of
    the channels against each other that every model reports (``OnlineEstimator.status["channels"]``, the
    ``fault`` column of ``vvenv estimate``; the same in C: ``c/vvenv_checks.c``). ``step`` returns the reason of a
    fault in this sample ("" if none; the reasons, in the order of their codes 1, 2, ..., are ``GUARD_REASONS``):

    - "gate": the plausibility gate masked a channel of this sample;
    - "wheel dropout": a wheel below ``DROPOUT_SHARE`` of the car's speed while it drives (the car's speed is the
      fastest wheel's, falling no faster than ``MAX_DECELERATION``: all four wheels at 0 at once are a drop-out,
      not a stop);
    - "yaw rate stuck": the yaw rate has not changed for ``STUCK_S`` while the steering moved ``STUCK_STEER``;
    - "frozen inputs": no input has changed for ``FROZEN_S`` while the car drives (a CAN bus that stopped);
    - "yaw rate unit": in cornering (speed > ``CORNERING_SPEED``, |a_y| and |r| vx > ``CORNERING_AY``: a race car's
      a_y vibrates by 2-4 m/s^2 on a straight) r vx / a_y is out of
      ``CONSISTENT_RATIO`` (1 in steady cornering; a yaw rate in deg/s reads 57, a flipped sign -1) for
      ``CONSISTENCY_S`` net of the cornering where it fits;
    - "steering sign": the steering-wheel angle's sign is opposite to the yaw rate's (both positive turning left)
      at speed, |r| > ``SIGN_YAW_RATE`` and |steering| > ``STUCK_STEER``, for ``CONSISTENCY_S`` net.

    The last two count up per contradicting sample and down per agreeing one (a counter-steer at the limit is
    brief); the fault is reported from where the count reaches ``CONSISTENCY_S`` until it is back at 0.
    ``faults`` counts the samples per reason since ``reset``."""

    def __init__(self, tire_radius: float, rate_hz: float = 100.0):
        self.radius = float(tire_radius)
        self.stuck_samples = max(1, round(STUCK_S * rate_hz))
        self.frozen_samples = max(1, round(FROZEN_S * rate_hz))
        self.consistency_samples = max(1, round(CONSISTENCY_S * rate_hz))
        self.max_drop = MAX_DECELERATION / rate_hz  # [m/s] per sample
        self.reset()

    def reset(self) -> None:
        self.speed = 0.0  # [m/s]
        self.r_last = None
        self.unchanged = 0
        self.steer_low = self.steer_high = 0.0
        self.last = None  # the previous sample's inputs
        self.frozen = 0  # samples no input has changed
        self.counts = [0, 0]  # yaw rate unit, steering sign: the net contradicting samples
        self.contradicts = [False, False]
        self.faults: dict[str, int] = {}

    def _consistency(self, i: int, contradicts: bool | None) -> bool:
        """Advance check i (0: yaw rate unit, 1: steering sign) by one sample that contradicts (True), agrees
        (False) or tells nothing (None); whether the check reports its fault now."""
        if contradicts is not None:
            n = self.counts[i] + (1 if contradicts else -1)
            self.counts[i] = min(max(n, 0), self.consistency_samples)
            if self.counts[i] >= self.consistency_samples:
                self.contradicts[i] = True
            elif self.counts[i] == 0:
                self.contradicts[i] = False
        return self.contradicts[i]

    def step(self, ax: float, ay: float, r: float, steering_wheel_angle: float, omega, gate_masked: bool) -> str:
        """The reason of this sample's fault ("" if none) from its gated inputs (a_x, a_y [m/s^2], r [rad/s],
        steering-wheel angle [rad], the wheel speeds [rad/s]) and whether the gate masked one of them."""
        reason = "gate" if gate_masked else ""
        self.speed = max(max(omega) * self.radius, self.speed - self.max_drop)
        driving = self.speed > DROPOUT_SPEED
        if not reason and driving and min(omega) * self.radius < DROPOUT_SHARE * self.speed:
            reason = "wheel dropout"
        if r != self.r_last:
            self.r_last, self.unchanged = r, 0
            self.steer_low = self.steer_high = steering_wheel_angle
        else:
            self.unchanged += 1
            self.steer_low = min(self.steer_low, steering_wheel_angle)
            self.steer_high = max(self.steer_high, steering_wheel_angle)
        if not reason and self.unchanged >= self.stuck_samples and self.steer_high - self.steer_low > STUCK_STEER:
            reason = "yaw rate stuck"
        now = (ax, ay, r, steering_wheel_angle, *omega)
        self.frozen = self.frozen + 1 if now == self.last else 0
        self.last = now
        if not reason and driving and self.frozen >= self.frozen_samples:
            reason = "frozen inputs"
        cornering = self.speed > CORNERING_SPEED and abs(ay) > CORNERING_AY and abs(r) * self.speed > CORNERING_AY
        ratio = r * self.speed / ay if cornering else 1.0
        unit = self._consistency(0, not CONSISTENT_RATIO[0] <= ratio <= CONSISTENT_RATIO[1] if cornering else None)
        telling = driving and abs(r) > SIGN_YAW_RATE and abs(steering_wheel_angle) > STUCK_STEER
        sign = self._consistency(1, (r > 0) != (steering_wheel_angle > 0) if telling else None)
        if not reason and unit:
            reason = "yaw rate unit"
        if not reason and sign:
            reason = "steering sign"
        if reason:
            self.faults[reason] = self.faults.get(reason, 0) + 1
        return reason


GUARD_REASONS = ("gate", "wheel dropout", "yaw rate stuck", "frozen inputs", "yaw rate unit", "steering sign")
GUARD_CODES = {reason: code for code, reason in enumerate(("", *GUARD_REASONS))}  # "" (none) 0, then 1, 2, ...


def guard_reason(code: int) -> str:
    """The reason of a guard's code (``GUARD_CODES``' inverse: 0 is "")."""
    return GUARD_REASONS[code - 1] if code else ""


REAR, FRONT, ROLL = 0, 1, 2  # the parameters of _JointRLS


class StiffnessIdentifier:
    """Online identification of C_f, C_r [N/rad] and the roll term by Eqs. (5) and (6) of the module docstring.

    Args:
        vehicle: an ``EstimatorVehicle`` (or what ``EstimatorVehicle.load`` takes); its given axle stiffnesses
            [N/rad] (``given_stiffness``: held, with the roll term at its typical value, or adapted from there when
            their std is given) and ``roll_gradient_deg_per_g`` (held) where set.
        rate_hz: the sample rate [Hz] of ``step``.

    Call ``step`` once per sample with the (low-pass filtered) measured a_y [m/s^2], r [rad/s], steering-wheel
    angle [rad] and the vx estimate [m/s]; ``value`` is the current ``Stiffness``.
    """

    def __init__(self, vehicle, rate_hz: float = 100.0):
        v = EstimatorVehicle.load(vehicle)
        self.m, self.iz, self.lf, self.lr, self.ratio = v.mass, v.yaw_inertia, v.lf, v.lr, v.steering_ratio
        self.dt = 1.0 / rate_hz
        self.decay = math.exp(-2.0 * math.pi * IDENTIFY_CUTOFF_HZ * self.dt)
        self.settle_samples = round(SETTLE_S / self.dt)
        self.given = given_stiffness(v)
        if self.given is None:
            c_f, c_r = v.prior_stiffness
            std_f, std_r = START_REL_STD / c_f, START_REL_STD / c_r
        else:  # the given value and its std (0: held) as the prior; std of 1/C = std of C / C^2
            c_f, c_r = self.given.front, self.given.rear
            std_f, std_r = self.given.front_std / c_f**2, self.given.rear_std / c_r**2
        # the roll term: held at the vehicle parameters' roll gradient, and at the typical one where a stiffness is
        # given to be held (a fixed physics prior: the roll term would absorb any error of the held stiffness)
        held = self.given is not None and not (self.given.front_std or self.given.rear_std)
        if v.roll_gradient_deg_per_g is not None:
            roll, roll_std = math.radians(v.roll_gradient_deg_per_g), 0.0  # g k = g * (deg/g in rad) / g
        else:
            roll, roll_std = G * ROLL_GRADIENT, 0.0 if held else ROLL_STD
        self.rls = _JointRLS((1.0 / c_r, 1.0 / c_f, roll), (std_r, std_f, roll_std), REGRESSION_STD, FORGETTING)
        self.reset()

    def reset(self, keep_stiffness: bool = True) -> None:
        """Forget the filters' past (a new log); what was identified so far is kept (the same car) unless
        ``keep_stiffness`` is False (then back to the start values)."""
        if not keep_stiffness:
            self.rls.reset()
        self.k = 0
        self.hold_until = 0  # no update before this sample (a fault and its settling)
        self.trusted: deque = deque(maxlen=trusted_snapshots(1.0 / self.dt))  # RLS snapshots of the last second
        self.prev = None  # (r, lr r, vx delta - lf r, vx F_yr, vx F_yf) of the previous sample
        self.integral = 0.0  # LI[a_y - r vx]
        self.hp = [0.0, 0.0, 0.0, 0.0]  # HP of lr r, vx delta - lf r, vx F_yr, vx F_yf
        self.roll_integral = 0.0  # LI[a_y]: the roll term's regressor

    def forces(self, ay: float, r: float, r_prev: float) -> tuple[float, float]:
        """(F_yf, F_yr) [N] of Eq. (1), dr/dt by the backward difference."""
        r_dot = (r - r_prev) / self.dt
        wheelbase = self.lf + self.lr
        return (self.lr * self.m * ay + self.iz * r_dot) / wheelbase, (
            self.lf * self.m * ay - self.iz * r_dot
        ) / wheelbase

    def step(self, ay: float, r: float, steering_wheel_angle: float, vx: float, fault: bool = False) -> None:
        """Advance one sample; update the estimates every ``DECIMATION``-th sample when excited. ``fault``: a
        channel of this sample is faulty (``IdentificationGuard``): no update now nor for ``SETTLE_S`` after, and
        at the start of a fault the estimates go back to where they were ``ROLLBACK_S`` before (a fault is seen
        late), the last trusted value."""
        if fault:  # no update; the filters start afresh after it (as on a new log): a fault's step in vx F_y
            # (vx 40 -> 0 m/s) would leave 5 % of itself in the high-passes after three time constants
            if self.k >= self.hold_until and self.trusted:  # a new fault: back to the last trusted value
                self.rls.restore(self.trusted[0])
            self.trusted.clear()
            self.k += 1
            self.hold_until = self.k + self.settle_samples
            self.prev, self.integral, self.roll_integral, self.hp = None, 0.0, 0.0, [0.0, 0.0, 0.0, 0.0]
            return
        r_prev = r if self.prev is None else self.prev[0]
        f_front, f_rear = self.forces(ay, r, r_prev)
        delta = steering_wheel_angle / self.ratio
        now = (r, self.lr * r, vx * delta - self.lf * r, vx * f_rear, vx * f_front)
        if self.prev is None:
            self.prev = now
        a = self.decay
        self.integral = a * self.integral + self.dt * (ay - r * vx)
        self.roll_integral = a * self.roll_integral + self.dt * ay
        for i in range(4):
            self.hp[i] = a * self.hp[i] + (now[i + 1] - self.prev[i + 1])
        self.prev = now
        self.k += 1
        if self.k < self.hold_until or self.k % DECIMATION:
            return
        self.trusted.append(self.rls.snapshot())
        if vx < IDENTIFY_MIN_SPEED:
            return
        theta0 = self.rls.theta0
        rear_phi, front_phi = -self.hp[2], -self.hp[3]
        if abs(rear_phi) * theta0[REAR] >= MIN_EXCITATION:
            self.rls.update(self.integral - self.hp[0], (rear_phi, 0.0, self.roll_integral))
        if abs(front_phi) * theta0[FRONT] >= MIN_EXCITATION:
            self.rls.update(self.integral - self.hp[1], (0.0, front_phi, self.roll_integral))

    @property
    def rear_stiffness(self) -> float:
        """C_r [N/rad] now (``value.rear``, without the rest)."""
        return 1.0 / max(self.rls.theta[REAR], 0.05 * self.rls.theta0[REAR])

    @property
    def rear_rel_std(self) -> float:
        """std(C_r) / C_r [-] now (``value.rear_std / value.rear``): std(1/C) / (1/C) to first order."""
        return math.sqrt(max(self.rls.var(REAR), 0.0)) / max(self.rls.theta[REAR], 0.05 * self.rls.theta0[REAR])

    @property
    def value(self) -> Stiffness:
        rls, out = self.rls, []
        for i in (FRONT, REAR):
            theta = max(rls.theta[i], 0.05 * rls.theta0[i])  # never infinite stiffness: 20x the start at most
            out.append((1.0 / theta, math.sqrt(max(rls.var(i), 0.0)) / (theta * theta)))
        source = "identified" if self.given is None else "given"
        roll_std = math.sqrt(max(rls.var(ROLL), 0.0))
        return Stiffness(out[0][0], out[1][0], out[0][1], out[1][1], rls.updates, source, rls.theta[ROLL], roll_std)


class PhysicsVy:
    """The lateral velocity of Eq. (7): the complementary filter of the rear axle's quasi-static velocity (2)
    and the body kinematics (4), given C_r [N/rad] and the roll term g k [-] per sample (given or identified):
    the kinematics use the body's lateral acceleration a_y (1 - g k); the axle force uses the measured a_y, as
    the identification does (its C_r is the one for the measured force)."""

    def __init__(self, vehicle, rate_hz: float = 100.0, cutoff_hz: float = PHYSICS_CUTOFF_HZ):
        v = EstimatorVehicle.load(vehicle)
        self.m, self.iz, self.lf, self.lr = v.mass, v.yaw_inertia, v.lf, v.lr
        self.dt = 1.0 / rate_hz
        self.decay = math.exp(-2.0 * math.pi * cutoff_hz * self.dt)
        self.reset()

    def reset(self) -> None:
        self.vy = None
        self.r_prev = None

    def step(self, ay: float, r: float, vx: float, c_rear: float, roll: float = G * ROLL_GRADIENT) -> float:
        """vy [m/s] after this sample (the quasi-static value at the first sample)."""
        r_prev = r if self.r_prev is None else self.r_prev
        self.r_prev = r
        f_rear = (self.lf * self.m * ay - self.iz * (r - r_prev) / self.dt) / (self.lf + self.lr)
        quasi_static = self.lr * r - vx * f_rear / c_rear
        if self.vy is None:
            self.vy = quasi_static
        else:
            a = self.decay
            self.vy = a * (self.vy + self.dt * (ay * (1.0 - roll) - r * vx)) + (1.0 - a) * quasi_static
        return self.vy


def given_stiffness(vehicle) -> Stiffness | None:
    """The axle stiffness the user gave (``EstimatorVehicle.front_axle_stiffness``, ``rear_axle_stiffness``
    [N/rad], e.g. from a skidpad or step-steer test, or from ``vvenv identify``), or None. With their std the
    identification starts from them and adapts (e.g. to the road's friction); without, they are held."""
    v = EstimatorVehicle.load(vehicle)
    if not v.stiffness_given:
        return None
    return Stiffness(
        v.front_axle_stiffness, v.rear_axle_stiffness, v.front_axle_stiffness_std, v.rear_axle_stiffness_std, 0, "given"
    )


def identify_signals(ay, r, swa, vx, vehicle, identifier: StiffnessIdentifier | None = None):
    """Run ``StiffnessIdentifier`` over one log's (filtered) a_y [m/s^2], r [rad/s], steering-wheel angle [rad]
    and vx estimate [m/s] (arrays); ``identifier``: one that already saw this car's earlier logs (warm), else a
    new one from ``vehicle``. Returns C_r [N/rad], the roll term g k [-] and the relative std of C_r [-] after
    each sample (lists) and the identifier."""
    ident = StiffnessIdentifier(vehicle) if identifier is None else identifier
    ident.reset()
    n = len(ay)
    c_r, roll, rel = [0.0] * n, [0.0] * n, [0.0] * n
    for k, (a, w, d, v) in enumerate(zip(*(list(map(float, x)) for x in (ay, r, swa, vx)), strict=True)):
        ident.step(a, w, d, v)
        c_r[k], roll[k], rel[k] = ident.rear_stiffness, ident.rls.theta[ROLL], ident.rear_rel_std
    return c_r, roll, rel, ident


def physics_signals(ay, r, vx, c_rear, roll, vehicle) -> list[float]:
    """``PhysicsVy`` over one log: vy_phys [m/s] per sample from a_y, r, vx and C_r, g k (per sample)."""
    phys = PhysicsVy(vehicle)
    columns = (list(map(float, x)) for x in (ay, r, vx, c_rear, roll))
    return [phys.step(a, w, v, c, k) for a, w, v, c, k in zip(*columns, strict=True)]


@dataclass(frozen=True)
class PhysicsSigma:
    """The standard deviation of a physics model's estimates: vx_std = ``vx_a`` [m/s] (a floor) and
    vy_std^2 = a^2 + (c s)^2 + (s rel)^2 [m/s], with s = |vy_phys - l_r r| the size of the tire's share of the
    physics vy (the rear slip vx F_yr / C_r, smoothed), ``c`` [-] the tire model's relative error (saturation,
    lag, the surface), and rel = std(C_r) / C_r the identification's own uncertainty, propagated to first order
    (s rel: the stiffness' uncertainty carried into vy). ``a`` [m/s], ``c`` fitted by Gaussian likelihood on
    cars the networks were not fitted to (``train.transfer.calibrate_physics_sigma``)."""

    vx_a: float
    a: float
    c: float

    def __post_init__(self):
        for name in ("vx_a", "a", "c"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise InvalidParameterError(f"PhysicsSigma.{name} must be finite and >= 0, got {value}")

    def vy_std(self, slip, rel_std):
        """vy_std [m/s] for the tire share ``slip`` = |vy_phys - l_r r| [m/s] and C_r's relative std [-]
        (floats or arrays)."""
        return np.sqrt(
            self.a * self.a + (self.c * np.asarray(slip)) ** 2 + (np.asarray(slip) * np.asarray(rel_std)) ** 2
        )
