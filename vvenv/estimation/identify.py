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

Each is a scalar linear regression y = theta phi, solved by recursive least squares with exponential
forgetting (Ljung, *System Identification*, 2nd ed., section 11.2) as a Kalman filter on theta with a random
walk: the covariance grows by 1 / ``forgetting`` per update and every update shrinks it. The update is frozen
(theta and its covariance held) while the excitation is poor: vx below ``IDENTIFY_MIN_SPEED`` or |phi| theta
(the slip velocity term the update would explain) below ``MIN_EXCITATION``. Updates are taken at 10 Hz
(every ``DECIMATION``-th sample): the high-passed signals are smooth at 100 Hz, and neighbouring samples would
count the same information ten times (an over-confident sigma).

What is identified is the stiffness the single-track formula (2) needs to explain the measured signals:
compliance steer included (the effective axle stiffness, ``vvenv.simulator.analysis.effective_axle_stiffness``)
and, in hard driving, the secant stiffness of the saturating tires (lower than the small-slip value).

The lateral velocity from it (``PhysicsVy``): a first-order complementary filter of (2) (right at low
frequency, but a quasi-static tire) and (4) (right in transients, drifts with the accelerometer's bias):

    vy_k = a (vy_{k-1} + dt (a_y - r vx)) + (1 - a) (l_r r - vx F_yr / C_r),   a = exp(-2 pi f_c dt)  (7)

numpy-free scalar maths: one sample costs a few microseconds in Python.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from vvenv.errors import InvalidParameterError

G = 9.81  # [m/s^2]
# Cornering stiffness per unit of static axle load where the identification starts [1/rad]: 15 /rad, the
# middle of the 7-25 /rad of real tires (Gillespie's radial passenger tires 6-11 /rad, the TNO 205/60R15
# passenger tire 13.3 /rad (Pacejka 2012, appendix 3), identified axle stiffnesses of performance cars ~21 /rad).
START_PER_LOAD = 15.0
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
FRONT_KEY = "front_axle_stiffness"  # [N/rad], both front tires, compliance included
REAR_KEY = "rear_axle_stiffness"  # [N/rad], both rear tires, compliance included
PHYSICS_CUTOFF_HZ = 0.5  # [Hz]: f_c of (7); of 0.2-5 Hz the least vy RMSE on Table 2 (the training campaign)


@dataclass(frozen=True)
class Stiffness:
    """Axle cornering stiffness estimates [N/rad] with their standard deviations [N/rad] and the share of
    samples that updated them (``updates``: count; ``source``: "given" or "identified")."""

    front: float
    rear: float
    front_std: float
    rear_std: float
    updates: int = 0
    source: str = "identified"


def start_stiffness(vehicle: dict) -> tuple[float, float]:
    """(C_f, C_r) [N/rad] where identification starts: ``START_PER_LOAD`` times each axle's static load."""
    wheelbase = vehicle["lf"] + vehicle["lr"]
    weight = vehicle["mass"] * G
    return START_PER_LOAD * weight * vehicle["lr"] / wheelbase, START_PER_LOAD * weight * vehicle["lf"] / wheelbase


class _ScalarRLS:
    """theta of y = theta phi by RLS with forgetting (module docstring), with the textbook parameter variance
    var(theta) = P s^2 (Ljung 2nd ed., eq. 11.50): P = 1 / (sum of forgotten phi^2 + prior), s^2 the forgotten
    mean of the squared residuals y - theta phi (starting at ``noise_std``^2)."""

    def __init__(self, theta0: float, std0: float, noise_std: float, forgetting: float):
        self.theta0, self.noise0 = theta0, noise_std * noise_std
        self.p0 = (std0 * std0) / self.noise0  # the prior as P (in units of the noise variance)
        self.forgetting = forgetting
        self.reset()

    def reset(self) -> None:
        self.theta, self.p, self.noise, self.updates = self.theta0, self.p0, self.noise0, 0

    @property
    def var(self) -> float:
        """var(theta) [(rad/N)^2]."""
        return self.p * self.noise

    def update(self, y: float, phi: float) -> None:
        lam = self.forgetting
        p = min(self.p / lam, self.p0)  # forgetting, never looser than the prior
        residual = y - phi * self.theta
        gain = p * phi / (phi * phi * p + 1.0)
        self.theta += gain * residual
        self.p = (1.0 - gain * phi) * p
        self.noise = lam * self.noise + (1.0 - lam) * residual * residual
        self.updates += 1


class StiffnessIdentifier:
    """Online identification of C_f, C_r [N/rad] by Eqs. (5) and (6) of the module docstring.

    Args:
        vehicle: a dict with mass [kg], yaw_inertia [kg m^2], lf, lr [m], steering_ratio [-].
        rate_hz: the sample rate [Hz] of ``step``.

    Call ``step`` once per sample with the (low-pass filtered) a_y [m/s^2], r [rad/s], steering-wheel angle
    [rad] and the vx estimate [m/s]; ``value`` is the current ``Stiffness``.
    """

    def __init__(self, vehicle: dict, rate_hz: float = 100.0):
        for key in ("mass", "yaw_inertia", "lf", "lr", "steering_ratio"):
            value = vehicle.get(key)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise InvalidParameterError(f"stiffness identification needs {key} > 0, got {value!r}")
        self.m, self.iz = float(vehicle["mass"]), float(vehicle["yaw_inertia"])
        self.lf, self.lr, self.ratio = float(vehicle["lf"]), float(vehicle["lr"]), float(vehicle["steering_ratio"])
        self.dt = 1.0 / rate_hz
        self.decay = math.exp(-2.0 * math.pi * IDENTIFY_CUTOFF_HZ * self.dt)
        c_f, c_r = start_stiffness(vehicle)
        self.front = _ScalarRLS(1.0 / c_f, START_REL_STD / c_f, REGRESSION_STD, FORGETTING)
        self.rear = _ScalarRLS(1.0 / c_r, START_REL_STD / c_r, REGRESSION_STD, FORGETTING)
        self.reset()

    def reset(self) -> None:
        """Forget the filters' past (a new log); the identified stiffness is kept (the same car)."""
        self.k = 0
        self.prev = None  # (r, lr r, vx delta - lf r, vx F_yr, vx F_yf) of the previous sample
        self.integral = 0.0  # LI[a_y - r vx]
        self.hp = [0.0, 0.0, 0.0, 0.0]  # HP of lr r, vx delta - lf r, vx F_yr, vx F_yf

    def forces(self, ay: float, r: float, r_prev: float) -> tuple[float, float]:
        """(F_yf, F_yr) [N] of Eq. (1), dr/dt by the backward difference."""
        r_dot = (r - r_prev) / self.dt
        wheelbase = self.lf + self.lr
        return (self.lr * self.m * ay + self.iz * r_dot) / wheelbase, (
            self.lf * self.m * ay - self.iz * r_dot
        ) / wheelbase

    def step(self, ay: float, r: float, steering_wheel_angle: float, vx: float) -> None:
        """Advance one sample; update the estimates every ``DECIMATION``-th sample when excited."""
        r_prev = r if self.prev is None else self.prev[0]
        f_front, f_rear = self.forces(ay, r, r_prev)
        delta = steering_wheel_angle / self.ratio
        now = (r, self.lr * r, vx * delta - self.lf * r, vx * f_rear, vx * f_front)
        if self.prev is None:
            self.prev = now
        a = self.decay
        self.integral = a * self.integral + self.dt * (ay - r * vx)
        for i in range(4):
            self.hp[i] = a * self.hp[i] + (now[i + 1] - self.prev[i + 1])
        self.prev = now
        self.k += 1
        if self.k % DECIMATION or vx < IDENTIFY_MIN_SPEED:
            return
        for rls, y, phi in (
            (self.rear, self.integral - self.hp[0], -self.hp[2]),
            (self.front, self.integral - self.hp[1], -self.hp[3]),
        ):
            if abs(phi) * rls.theta0 >= MIN_EXCITATION:
                rls.update(y, phi)

    @property
    def value(self) -> Stiffness:
        out = []
        for rls in (self.front, self.rear):
            theta = max(rls.theta, 0.05 * rls.theta0)  # never infinite stiffness: 20x the start at most
            out.append((1.0 / theta, math.sqrt(rls.var) / (theta * theta)))
        return Stiffness(out[0][0], out[1][0], out[0][1], out[1][1], self.rear.updates, "identified")


class PhysicsVy:
    """The lateral velocity of Eq. (7): the complementary filter of the rear axle's quasi-static velocity (2)
    and the body kinematics (4), given C_r [N/rad] per sample (given or identified)."""

    def __init__(self, vehicle: dict, rate_hz: float = 100.0, cutoff_hz: float = PHYSICS_CUTOFF_HZ):
        self.m, self.iz = float(vehicle["mass"]), float(vehicle["yaw_inertia"])
        self.lf, self.lr = float(vehicle["lf"]), float(vehicle["lr"])
        self.dt = 1.0 / rate_hz
        self.decay = math.exp(-2.0 * math.pi * cutoff_hz * self.dt)
        self.reset()

    def reset(self) -> None:
        self.vy = None
        self.r_prev = None

    def step(self, ay: float, r: float, vx: float, c_rear: float) -> float:
        """vy [m/s] after this sample (the quasi-static value at the first sample)."""
        r_prev = r if self.r_prev is None else self.r_prev
        self.r_prev = r
        f_rear = (self.lf * self.m * ay - self.iz * (r - r_prev) / self.dt) / (self.lf + self.lr)
        quasi_static = self.lr * r - vx * f_rear / c_rear
        if self.vy is None:
            self.vy = quasi_static
        else:
            a = self.decay
            self.vy = a * (self.vy + self.dt * (ay - r * vx)) + (1.0 - a) * quasi_static
        return self.vy


def given_stiffness(vehicle: dict) -> Stiffness | None:
    """The axle stiffness a vehicle's parameters carry (``front_axle_stiffness``, ``rear_axle_stiffness``
    [N/rad], e.g. from a skidpad or step-steer test, or from ``vvenv identify``), or None. The rear one alone
    is enough for the estimator (the front is then taken from the start ratio)."""
    rear = vehicle.get(REAR_KEY)
    if rear is None:
        return None
    front = vehicle.get(FRONT_KEY)
    if front is None:
        start_f, start_r = start_stiffness(vehicle)
        front = float(rear) * start_f / start_r
    return Stiffness(
        float(front),
        float(rear),
        float(vehicle.get(FRONT_KEY + "_std", 0.0)),
        float(vehicle.get(REAR_KEY + "_std", 0.0)),
        0,
        "given",
    )


def identify_signals(ay, r, swa, vx, vehicle: dict, identifier: StiffnessIdentifier | None = None):
    """Run ``StiffnessIdentifier`` over one log's (filtered) a_y [m/s^2], r [rad/s], steering-wheel angle [rad]
    and vx estimate [m/s] (arrays); ``identifier``: one that already saw this car's earlier logs (warm), else a
    new one. Returns (C_f, C_r) [N/rad] after each sample (arrays) and the identifier."""
    ident = StiffnessIdentifier(vehicle) if identifier is None else identifier
    ident.reset()
    n = len(ay)
    c_f, c_r = [0.0] * n, [0.0] * n
    for k, (a, w, d, v) in enumerate(zip(*(list(map(float, x)) for x in (ay, r, swa, vx)), strict=True)):
        ident.step(a, w, d, v)
        value = ident.value
        c_f[k], c_r[k] = value.front, value.rear
    return c_f, c_r, ident


def physics_signals(ay, r, vx, c_rear, vehicle: dict) -> list[float]:
    """``PhysicsVy`` over one log: vy_phys [m/s] per sample from a_y, r, vx and C_r (scalar or per sample)."""
    phys = PhysicsVy(vehicle)
    n = len(ay)
    c = [float(c_rear)] * n if not hasattr(c_rear, "__len__") else list(map(float, c_rear))
    return [phys.step(a, w, v, cr) for a, w, v, cr in zip(*(list(map(float, x)) for x in (ay, r, vx)), c, strict=True)]
