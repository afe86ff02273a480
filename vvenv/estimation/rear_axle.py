"""The rear-axle filter: vy from the gyro and the rear axle's slip, its stiffness identified online
(``vvenv estimate --model rear_axle``).

Why the rear axle: the yaw rate r and the speed vx fix the rear axle's lateral force in steady cornering without
the steering or the accelerometer. The moment balance about the front axle gives F_yr = m_r a_y (m_r = m l_f / L
the rear axle's static mass share; the yaw-acceleration term I_z dr/dt / L is left out: it moved the real cars'
vy by < 0.003 m/s), and a_y = r vx in steady cornering, so the rear axle's slip angle is alpha_r = m_r r vx / C_r
and

    vy = l_r r - vx alpha_r = l_r r - theta m_r vx^2 r (1 + |r vx| / (3 mu g)),      theta = 1 / C_r [rad/N],

the single-track model's steady state (Gillespie, *Fundamentals of Vehicle Dynamics*, ch. 6, steady-state
cornering: alpha_r = W_r V^2 / (C_alpha_r g R), with V / R = r) with the rear axle's first saturation term: the
brush model (Pacejka, *Tire and Vehicle Dynamics*, 3rd ed., section 3.2) F = 3 mu F_z t (1 - |t| + t^2 / 3),
t = C tan(alpha) / (3 mu F_z), inverts to tan(alpha) = F / C (1 + |F| / (3 mu F_z) + ...), and F / F_z = r vx / g
for the rear axle (F_z = m_r g). At 0.95 g it makes the slip 1.32x the linear axle's; mu is the dry road's peak
friction (``RearAxleTuning.mu``), whose error moves the term little (mu 0.8 and 1.2: at most 0.003 m/s from mu = 1
on every set, docs/design.md); on a slippery road the term stays small and the axle linear, and near the limit it
under-reads the brush model's slip (1.32x against 2.0x at 0.95 g), the price of not knowing mu. Lagged by the
lateral mode's time constant tau = m vx / (C_f + C_r) (the first-order response of the lateral balance). Nothing
of the front axle enters: a steering gain that is off, the front tires' compliance or their saturation (an
understeering car at the limit) do not move vy.

theta is identified online from the accelerometer without trusting its offset or its slow errors: the integral
of a_y - r vx is vy itself plus the offset's ramp and a constant, so after a high-pass H that removes both
(a 2nd-order Butterworth at ``highpass_hz``; of the integral as one biquad, so that no state grows with the
offset), y = H(lag(l_r r)) - H(int (a_y - r vx) dt) = theta x with x = H(lag(m_r vx^2 r (1 + |r vx| / (3 mu g)))):
a linear measurement of a constant parameter. In the textbook's terms (Simon, *Optimal State Estimation*, ch. 3
and 5: the Kalman filter of a constant, F = 1, Q = 0, in its information form) with the prior
theta_0 = 1 / C_r,prior and P_0 = (rel_std theta_0)^2:

    P^-1 = P_0^-1 + sum x^2 / R,       theta = P (theta_0 / P_0 + sum x y / R),

R the measurement's noise, estimated as the mean square of the innovations y - theta x so far (the filter learns
how well the model explains the car), floored at the gyro's (l_r r_std)^2. Below ``v_min``, and for the HP's
start-up transient, nothing is learnt; theta is held within [1 / (bound C_r,prior), bound / C_r,prior].

vy_std^2 = x_lag^2 P + R + (l_r r_std)^2 + u (slip_std (l_r r - vy))^2: the stiffness's remaining uncertainty
carried into vy, the model's error that the identification sees (above the high-pass), the gyro's offset through
l_r r, and the slow part of the axle model's error: the slip term scaled by u = min(sum e^2 / sum (theta x)^2, 1),
the share of the high-passed data the model leaves unexplained so far (1 before it has learnt; ``slip_std`` 1.01
from the fleet); x_lag = lag(m_r vx^2 r (1 + |r vx| / (3 mu g))). At low speed vx^2 -> 0 and vy -> l_r r, the kinematic
single-track model (Rajamani section 2.2), with no blend to tune.
"""

from __future__ import annotations

import ctypes
import math
from dataclasses import dataclass, fields, replace

import numpy as np

from vvenv import __version__
from vvenv.compiler import compile_shared
from vvenv.errors import InvalidParameterError
from vvenv.estimation.c_files import c_file
from vvenv.estimation.vehicle import EstimatorVehicle
from vvenv.estimation.wheel_speed import STEER_LIMIT
from vvenv.simulator.vehicles import WIDE

STANDARD_GRAVITY = 9.80665  # [m/s^2] (ISO 80000-3)

# The prior's relative std of the per-load cornering stiffness: the std of ln(K_y / F_z) over the fleet of real
# tires that ``vehicles.WIDE`` spans (7-24 /rad, cited there), log-uniform: ln(24 / 7) / sqrt(12) = 0.356.
PRIOR_REL_STD = math.log(WIDE.cornering_stiffness[1] / WIDE.cornering_stiffness[0]) / math.sqrt(12.0)


@dataclass(frozen=True)
class RearAxleTuning:
    """The rear-axle filter's settings (the module docstring).

    Attributes:
        highpass_hz: [Hz] the cut-off of the high-pass on both sides of the identification: 0.3, above the drift of
            the a_y integral (offset, bank and roll change over seconds, < 0.1 Hz) and below the lateral mode's
            bandwidth 1 / (2 pi tau), 0.5-1.6 Hz for tau = 0.1-0.3 s (the measured sensitivity: docs/design.md).
        rel_std: the prior's relative std of 1 / C_r: ``PRIOR_REL_STD`` (0.356, cited there).
        bound: the identified C_r stays within [C_r,prior / bound, bound C_r,prior]: 4, i.e. 3.75-60 /rad per
            newton of load, beyond every tire from worn winter tires (4.5 /rad) to slicks (34 /rad).
        v_min: [m/s] below it nothing is learnt: 3 (the slip there is below the wheels' noise).
        settle: the HP's start-up transient, in its time constants 1 / (2 pi highpass_hz): 5 (e^-5 < 1 %).
        r_std: [rad/s] the gyro's offset and noise: 0.01 (``KalmanTuning.r_std``, cited there).
        slip_std: the scale of the slip term's share in vy_std (the axle model's slow error: the slip term l_r r - vy
            times the square root of the share of the high-passed data the model leaves unexplained, so a car the
            model explains well gets a small sigma): 1.01, the maximum-likelihood value (Gaussian, grid of 0.01;
            ``python -m train.rear_axle_sigma``) on the simulated training fleet (``vvenv record --campaign fleet
            --cars 60``: 60 random cars of ``vehicles.WIDE``), not on any real car; 1 would be that share itself.
        mu: the road's peak friction in the rear axle's saturation term [-]: 1.0, dry asphalt (Wong, *Theory of
            Ground Vehicles*, Table 1.3: peak 0.8-0.9 for passenger tires; race tires above 1): the term is the
            brush model's first, so a mu off by 20 % moves vy by at most 0.003 m/s on the measured sets.
    """

    highpass_hz: float = 0.3
    rel_std: float = PRIOR_REL_STD
    bound: float = 4.0
    v_min: float = 3.0
    settle: float = 5.0
    r_std: float = 0.01
    slip_std: float = 1.01
    mu: float = 1.0

    def __post_init__(self):
        for f in fields(self):
            value = getattr(self, f.name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise InvalidParameterError(f"RearAxleTuning.{f.name} must be finite and > 0, got {value!r}")
        if self.bound < 1:
            raise InvalidParameterError(f"RearAxleTuning.bound must be >= 1, got {self.bound}")


def butterworth_highpass(cutoff_hz: float, rate_hz: float) -> tuple[float, float, float, float, float]:
    """(b0, b1, b2, a1, a2) of the 2nd-order Butterworth high-pass by the bilinear transform with pre-warping
    (a_0 = 1): the same coefficients as ``scipy.signal.butter(2, cutoff_hz, "highpass", fs=rate_hz)``."""
    if not 0 < cutoff_hz < rate_hz / 2:
        raise InvalidParameterError(f"the high-pass cut-off must be in (0, {rate_hz / 2}) Hz, got {cutoff_hz}")
    k = math.tan(math.pi * cutoff_hz / rate_hz)
    norm = 1.0 / (1.0 + math.sqrt(2.0) * k + k * k)
    return norm, -2.0 * norm, norm, 2.0 * (k * k - 1.0) * norm, (1.0 - math.sqrt(2.0) * k + k * k) * norm


# The constants of one car and tuning, in the order of the C struct ``vv_ra_car`` (c/rear_axle.c).
CAR_FIELDS = ("lr", "rear_mass", "tau_per_speed", "theta0", "p0", "b0", "b1", "b2", "a1", "a2", "start_samples",
              "v_min", "bound", "floor_var", "slip_std", "dt", "learn", "saturation")  # fmt: skip
STATE_FIELDS = ("lag_kin", "lag_slip", "hp0", "hp1", "hp2", "hp3", "hp4", "hp5", "sxx", "sxy", "see",
                "learnt", "samples", "theta", "p", "r_var", "syy")  # fmt: skip


class RearAxleFilter:
    """The filter of the module docstring for one car: ``step(vx, steering_wheel_angle, r, ay) -> (vy, vy_std)``
    per sample (the steering is not read: the signature is the single-track filter's), in numpy (Python floats:
    the reference of ``CompiledRearAxle``).

    Args:
        vehicle: an ``EstimatorVehicle`` (or what ``EstimatorVehicle.load`` takes). A given C_r is the prior's
            centre with its given std (``rear_axle_stiffness_std``; 0: held, nothing learnt), else the per-load
            prior (``EstimatorVehicle.prior_stiffness``) with ``tuning.rel_std``.
        tuning: ``RearAxleTuning``.
        rate_hz: the sample rate [Hz].
    """

    def __init__(self, vehicle, tuning: RearAxleTuning | None = None, rate_hz: float = 100.0):
        self.vehicle = EstimatorVehicle.load(vehicle)
        self.tuning = t = tuning or RearAxleTuning()
        if not (math.isfinite(rate_hz) and rate_hz > 0):
            raise InvalidParameterError(f"rate_hz must be finite and > 0, got {rate_hz}")
        v = self.vehicle
        prior_f, prior_r = v.prior_stiffness
        front = v.front_axle_stiffness if v.stiffness_given else prior_f
        rear = v.rear_axle_stiffness if v.stiffness_given else prior_r
        theta0 = 1.0 / rear  # [rad/N]
        theta0_std = v.rear_axle_stiffness_std / rear**2 if v.stiffness_given else t.rel_std * theta0  # first order
        learn = theta0_std > 0
        self.car = dict(
            zip(
                CAR_FIELDS,
                (
                    v.lr,
                    v.mass * v.lf / v.wheelbase,  # m_r [kg]
                    v.mass / (front + rear),  # tau / vx [s^2/m]
                    theta0,
                    theta0_std**2 if learn else 1.0,  # P_0 (unused when held)
                    *butterworth_highpass(t.highpass_hz, rate_hz),
                    t.settle / (2.0 * math.pi * t.highpass_hz) * rate_hz,
                    t.v_min,
                    t.bound,
                    (v.lr * t.r_std) ** 2,
                    t.slip_std,
                    1.0 / rate_hz,
                    1.0 if learn else 0.0,
                    1.0 / (3.0 * t.mu * STANDARD_GRAVITY),  # [s^2/m]: |r vx| / (3 mu g) is the saturation term
                ),
                strict=True,
            )
        )
        self.reset()

    def reset(self, r0: float = 0.0) -> None:
        """A cold start: theta at its prior, every filter state at zero (``r0`` is not needed: the signature is
        the single-track filter's)."""
        state = dict.fromkeys(STATE_FIELDS, 0.0)
        state["theta"] = self.car["theta0"]
        state["p"] = self.car["p0"] if self.car["learn"] else 0.0
        self.state = state

    @property
    def rear_stiffness(self) -> tuple[float, float]:
        """(C_r, its std) [N/rad] in use: 1 / theta and the std from P (first order)."""
        return _c_rear(_bounded(self.state["theta"], self.car), self.state["p"])

    @property
    def at_bound(self) -> bool:
        """Whether the identified theta is held at the filter's bound (the log pushes C_r beyond every tire: vy then
        rests on the bound, not on this car's tire)."""
        theta = self.state["theta"]
        return theta != _bounded(theta, self.car)

    @property
    def evidence(self) -> tuple[float, float]:
        """What this log told about theta: (sum x^2 / R, sum x y / R) (0, 0 before R is known), to pool logs
        (``pooled_rear_stiffness``)."""
        s = self.state
        return (s["sxx"] / s["r_var"], s["sxy"] / s["r_var"]) if s["r_var"] > 0 else (0.0, 0.0)

    def run(self, vx, steering_wheel_angle, r, ay) -> np.ndarray:
        """(n, 4) per sample of the arrays vx [m/s], steering-wheel angle [rad] (not read), r [rad/s], a_y [m/s^2],
        continuing from the current state: vy, vy_std [m/s] (``step``'s) and C_r, its std [N/rad] in use after the
        sample (``rear_stiffness``)."""
        out = np.empty((len(vx), 4))
        for i, row in enumerate(zip(vx, steering_wheel_angle, r, ay, strict=True)):
            vy, vy_std = self.step(*row)
            out[i] = vy, vy_std, _bounded(self.state["theta"], self.car), self.state["p"]
        return _with_stiffness(out)

    def step(self, vx: float, steering_wheel_angle: float, r: float, ay: float) -> tuple[float, float]:
        """(vy [m/s], vy_std [m/s]) after this sample: vx [m/s] (the wheels'), r [rad/s], ay [m/s^2]."""
        c, s = self.car, self.state
        dt = c["dt"]
        alpha = dt / (c["tau_per_speed"] * max(vx, 0.5) + dt)  # the lateral mode's lag (its 1/vx floored)
        s["lag_kin"] += alpha * (c["lr"] * r - s["lag_kin"])
        s["lag_slip"] += alpha * (c["rear_mass"] * vx * vx * r * (1.0 + abs(r * vx) * c["saturation"]) - s["lag_slip"])
        z = _highpass_of_sum(c, s, "hp0", "hp1", (ay - r * vx) * dt)
        a = _highpass(c, s, "hp2", "hp3", s["lag_kin"])
        x = _highpass(c, s, "hp4", "hp5", s["lag_slip"])
        s["samples"] += 1.0
        if c["learn"] and vx > c["v_min"] and s["samples"] > c["start_samples"]:
            y = a - z
            innovation = y - s["theta"] * x
            s["see"] += innovation * innovation
            s["sxx"] += x * x
            s["sxy"] += x * y
            explained = s["theta"] * x
            s["syy"] += explained * explained
            s["learnt"] += 1.0
            if s["learnt"] > 100.0:  # R from at least 1 s of innovations, never below the gyro's floor
                s["r_var"] = max(s["see"] / s["learnt"], c["floor_var"])
                s["p"] = 1.0 / (1.0 / c["p0"] + s["sxx"] / s["r_var"])
                s["theta"] = s["p"] * (c["theta0"] / c["p0"] + s["sxy"] / s["r_var"])
        slip = _bounded(s["theta"], c) * s["lag_slip"]
        share = c["slip_std"] * slip
        # the share of the high-passed data the model leaves unexplained (1 until it has learnt)
        unexplained = min(s["see"] / s["syy"], 1.0) if s["learnt"] > 100.0 and s["syy"] > 0.0 else 1.0
        var = s["lag_slip"] * s["lag_slip"] * s["p"] + s["r_var"] + c["floor_var"] + share * share * unexplained
        return s["lag_kin"] - slip, math.sqrt(var)


def _c_rear(theta, p):
    """(C_r, its std) [N/rad] of theta [rad/N] and its variance P (floats or arrays): 1 / theta and sqrt(P) /
    theta^2 (first order)."""
    return 1.0 / theta, np.sqrt(p) / (theta * theta)


def _with_stiffness(out: np.ndarray) -> np.ndarray:
    """Columns (vy, vy_std, theta, P) -> (vy, vy_std, C_r, C_r std) (``_c_rear``)."""
    return np.column_stack([out[:, 0], out[:, 1], *_c_rear(out[:, 2], out[:, 3])])


def with_rear_stiffness(vehicle, rear: float, rear_std: float) -> EstimatorVehicle:
    """``vehicle`` given C_r [N/rad] with its std (the filter's prior: held where the std is 0) and C_f, which the
    filter does not identify, at the per-load prior's ratio C_f / C_r (its std scaled alike)."""
    car = EstimatorVehicle.load(vehicle)
    prior_f, prior_r = car.prior_stiffness
    ratio = prior_f / prior_r
    return replace(car, front_axle_stiffness=rear * ratio, rear_axle_stiffness=rear,
                   front_axle_stiffness_std=rear_std * ratio, rear_axle_stiffness_std=rear_std)  # fmt: skip


def explained_logs(vehicle, evidence, tuning: RearAxleTuning | None = None) -> list[bool]:
    """Per log of ``evidence`` (each ``RearAxleFilter.evidence``): whether its own C_r (1 / theta_i, theta_i = e_xy
    / e_xx, without the prior) lies within the filter's bound of the per-load prior, [C_r,prior / bound, bound
    C_r,prior] (3.75-60 /rad per newton of load: every tire from worn winter tires to slicks), widened by 2 of its
    own std 1 / sqrt(e_xx) (a short log's noisy theta_i is kept, even a slightly negative one). A log outside it (a
    confidently negative C_r included: vy above l_r r in its turns) is one the rear-axle model does not explain
    (the gyro and the accelerometer out of step: a gyro 100 ms late puts a race lap's 124 kN/rad at 434; a changed
    load, a trailer); its evidence is left out of the pooling and ``vvenv identify`` names it. A log with no
    evidence (nothing learnt) is not explained either."""
    return _explained(RearAxleFilter(EstimatorVehicle.load(vehicle).without_stiffness(), tuning).car, evidence)


def _explained(car: dict, evidence) -> list[bool]:
    """``explained_logs`` for the filter's constants ``car`` (``RearAxleFilter.car``)."""
    low, high = car["theta0"] / car["bound"], car["theta0"] * car["bound"]
    return [bool(xx > 0 and low - 2.0 / math.sqrt(xx) <= xy / xx <= high + 2.0 / math.sqrt(xx)) for xx, xy in evidence]


def pooled_rear_stiffness(vehicle, evidence, tuning: RearAxleTuning | None = None) -> tuple[float, float]:
    """(C_r, its std) [N/rad] of the car from the per-load prior and the ``evidence`` of several logs of it (each
    log's ``RearAxleFilter.evidence``, its own R), bounded as the filter bounds it; the logs the model does not
    explain (``explained_logs``) left out. What ``vvenv identify`` writes and ``vvenv evaluate-real`` gives a car's
    other logs (leave one out).

    The logs are pooled as the random-effects model of meta-analysis pools studies (DerSimonian and Laird,
    *Controlled Clinical Trials* 7, 1986): each log's theta_i = e_xy / e_xx with variance v_i = 1 / e_xx (its
    information form) is the car's theta plus a log effect of variance tau^2 (what differs between logs: surface,
    load, tires' temperature; and the information form's overcount of correlated samples), tau^2 from the logs'
    heterogeneity Q = sum w_i (theta_i - theta_fixed)^2, w_i = 1 / v_i:

        tau^2 = max(0, (Q - (k - 1)) / (sum w_i - sum w_i^2 / sum w_i)),   w*_i = 1 / (v_i + tau^2),
        theta_car = sum w*_i theta_i / sum w*_i,   var(theta_car) = 1 / sum w*_i,

    then combined with the prior as one more measurement. The std is that of the car's mean C_r, not the spread of
    one log's (tau); with one log, or logs that agree (tau^2 = 0), it is the information form summed over the logs.
    """
    car = RearAxleFilter(EstimatorVehicle.load(vehicle).without_stiffness(), tuning).car
    info, weighted = 1.0 / car["p0"], car["theta0"] / car["p0"]
    used = _explained(car, evidence)  # (the same filter's constants: built once)
    logs = [(xy / xx, 1.0 / xx) for (xx, xy), ok in zip(evidence, used, strict=True) if ok]
    if logs:
        theta_i, var_i = np.array(logs).T
        w = 1.0 / var_i
        fixed = (w * theta_i).sum() / w.sum()
        heterogeneity = (w * (theta_i - fixed) ** 2).sum()
        spread = w.sum() - (w * w).sum() / w.sum()
        # spread > 0 for two logs or more, but rounds to 0 where one log's weight dwarfs the others' (> 1e16 x)
        tau2 = max(0.0, (heterogeneity - (len(logs) - 1)) / spread) if len(logs) > 1 and spread > 0 else 0.0
        w_star = 1.0 / (var_i + tau2)
        info += w_star.sum()
        weighted += (w_star * theta_i).sum()
    theta = _bounded(float(weighted / info), car)
    return 1.0 / theta, math.sqrt(1.0 / info) / theta**2


def _bounded(theta: float, c: dict) -> float:
    return min(max(theta, c["theta0"] / c["bound"]), c["theta0"] * c["bound"])


def _highpass_of_sum(c: dict, s: dict, k0: str, k1: str, u: float) -> float:
    """The high-pass of the running sum of ``u`` as one biquad: the sum's pole 1 / (1 - z^-1) cancels one of the
    high-pass's two zeros, b0 (1 - z^-1)^2, leaving b0 (1 - z^-1) / (1 + a1 z^-1 + a2 z^-2), whose states stay
    bounded whatever the accelerometer's offset (a float32 sum of it would lose its precision as it grows)."""
    y = c["b0"] * u + s[k0]  # transposed direct form II
    s[k0] = s[k1] - c["b0"] * u - c["a1"] * y
    s[k1] = -(c["a2"] * y)
    return y


def _highpass(c: dict, s: dict, k0: str, k1: str, u: float) -> float:
    y = c["b0"] * u + s[k0]  # transposed direct form II
    s[k0] = c["b1"] * u - c["a1"] * y + s[k1]
    s[k1] = c["b2"] * u - c["a2"] * y
    return y


COMPILE_FLAGS = ("-std=c99", "-O2", "-ffp-contract=off")  # no FMA: the reference's rounding
_THETA, _P = STATE_FIELDS.index("theta"), STATE_FIELDS.index("p")


class CompiledRearAxle(RearAxleFilter):
    """``RearAxleFilter`` as compiled C (``c/rear_axle.c``, the same operations: equal bits): ``step`` one sample
    in one ctypes call, ``run`` a whole block in one."""

    _library = None

    def __init__(self, vehicle, tuning: RearAxleTuning | None = None, rate_hz: float = 100.0):
        if CompiledRearAxle._library is None:
            lib = ctypes.CDLL(str(compile_shared("rear_axle", c_file("rear_axle.c"), COMPILE_FLAGS)))
            real_p = ctypes.POINTER(ctypes.c_double)
            lib.vv_ra_step.argtypes = [real_p, real_p, ctypes.c_double, ctypes.c_double, ctypes.c_double, real_p]
            lib.vv_ra_step.restype = None
            lib.vv_ra_run.argtypes = [real_p, real_p, ctypes.c_long, real_p, real_p]
            lib.vv_ra_run.restype = None
            CompiledRearAxle._library = lib
        self._lib = CompiledRearAxle._library
        self._out = (ctypes.c_double * 2)()
        super().__init__(vehicle, tuning, rate_hz)
        self._car = (ctypes.c_double * len(CAR_FIELDS))(*(self.car[k] for k in CAR_FIELDS))

    @property
    def state(self) -> dict:
        """The C state as the reference's dict (a copy)."""
        return dict(zip(STATE_FIELDS, self._state, strict=True))

    @state.setter
    def state(self, value: dict) -> None:
        self._state = (ctypes.c_double * len(STATE_FIELDS))(*(value[k] for k in STATE_FIELDS))

    @property
    def rear_stiffness(self) -> tuple[float, float]:
        """As ``RearAxleFilter.rear_stiffness``, read from the C state without copying it (the envs ask per step)."""
        return _c_rear(_bounded(self._state[_THETA], self.car), self._state[_P])

    def step(self, vx: float, steering_wheel_angle: float, r: float, ay: float) -> tuple[float, float]:
        """One sample (as ``RearAxleFilter.step``)."""
        self._lib.vv_ra_step(self._state, self._car, vx, r, ay, self._out)
        return self._out[0], self._out[1]

    def run(self, vx, steering_wheel_angle, r, ay) -> np.ndarray:
        """As ``RearAxleFilter.run``, the whole block in one call of the C."""
        rows = np.ascontiguousarray(np.stack([vx, r, ay], axis=1), dtype=np.float64)
        if not np.isfinite(rows).all():
            bad = int(np.flatnonzero(~np.isfinite(rows).all(axis=1))[0])
            raise InvalidParameterError(f"non-finite input in sample {bad}: {rows[bad]}")
        out = np.empty((len(rows), 4))
        real_p = ctypes.POINTER(ctypes.c_double)
        self._lib.vv_ra_run(self._state, self._car, len(rows), rows.ctypes.data_as(real_p), out.ctypes.data_as(real_p))
        return _with_stiffness(out)


def wheel_constants(vehicle: EstimatorVehicle) -> tuple[float, ...]:
    """The six constants of ``c/wheel_vx.c`` (``wheel_speed.wheel_vx`` in C) for ``vehicle``: R_eff, the steering
    ratio, the wheelbase, half the front and the rear track, the road-wheel angle's limit ``STEER_LIMIT``."""
    v = vehicle
    return v.tire_radius, v.steering_ratio, v.lf + v.lr, v.track_front / 2, v.track_rear / 2, STEER_LIMIT


REALS = {"float": ("float", "%.9g"), "double": ("double", "%.17g")}  # C type, digits that round-trip it


def c_source(vehicle, real: str = "float", tuning: RearAxleTuning | None = None) -> tuple[str, str]:
    """``(header, source)``: ``vvenv_rear_axle.h`` and ``vvenv_rear_axle.c``, the rear-axle filter for one car in
    C99 (``c/rear_axle.c`` in ``real``, single-precision maths throughout for float, its constants baked in; needs
    libm's sqrt). API on a caller-owned
    ``vvenv_ra_state``: ``vvenv_ra_reset`` (a cold start) and ``vvenv_ra_step`` (one 100 Hz sample: ax, ay
    [m/s^2], r [rad/s], steering-wheel angle [rad], omega_fl, omega_fr, omega_rl, omega_rr [rad/s] in; vx, vy,
    vy_std [m/s] out, vx the median of the wheels carried to the CG: ``wheel_speed.wheel_vx``). The plausibility
    gate and the channel guard of
    ``vvenv estimate`` are not in it: the ECU's own signal checks come first.
    """
    if real not in REALS:
        raise InvalidParameterError(f"real must be one of {', '.join(REALS)}, got {real!r}")
    c_type, digits = REALS[real]
    ref = RearAxleFilter(vehicle, tuning)
    car, name = ref.vehicle, ref.vehicle.name or "the car"
    values = lambda xs: ", ".join(digits % x for x in xs)  # noqa: E731
    wheels = wheel_constants(car)
    header = f"""/* The rear-axle filter (vvenv.estimation.rear_axle) for {name}, {c_type}, C99, vvenv {__version__}.
 * vy = l_r r - m_r vx^2 r (1 + |r vx| / (3 mu g)) / C_r lagged by the lateral mode, C_r identified online from
 * a_y (docs/design.md).
 */
#ifndef VVENV_REAR_AXLE_H
#define VVENV_REAR_AXLE_H

#define VVENV_RA_STATE_SIZE {len(STATE_FIELDS)}
#define VVENV_RA_RATE_HZ 100
typedef struct {{ {c_type} s[VVENV_RA_STATE_SIZE]; }} vvenv_ra_state;

/* A cold start: C_r at its prior ({1.0 / ref.car["theta0"]:.0f} N/rad). */
void vvenv_ra_reset(vvenv_ra_state *state);
/* One sample: in[8] = ax, ay [m/s^2], yaw rate [rad/s], steering-wheel angle [rad], omega_fl, omega_fr,
 * omega_rl, omega_rr [rad/s]; out[3] = vx, vy, vy_std [m/s] (body frame, centre of gravity, y left). */
void vvenv_ra_step(vvenv_ra_state *state, const {c_type} in[8], {c_type} out[3]);

#endif
"""
    single = "#define VV_FLOAT 1\n" if real == "float" else ""
    source = f"""#define VV_REAL {c_type}
{single}#include "vvenv_rear_axle.h"
{c_file("rear_axle.c")}
/* The car: rear_axle.CAR_FIELDS. */
static const vv_real VV_RA_CAR[{len(CAR_FIELDS)}] = {{{values(ref.car[k] for k in CAR_FIELDS)}}};
static const vv_real VV_RA_START[VVENV_RA_STATE_SIZE] = {{{values(ref.state[k] for k in STATE_FIELDS)}}};
/* vx from the wheels (vvenv.estimation.wheel_speed): R_eff, steering ratio, wheelbase, half tracks, lock. */
static const vv_real VV_WHEEL[6] = {{{values(wheels)}}};

{c_file("wheel_vx.c")}
void vvenv_ra_reset(vvenv_ra_state *state) {{
    for (int i = 0; i < VVENV_RA_STATE_SIZE; i++) state->s[i] = VV_RA_START[i];
}}

void vvenv_ra_step(vvenv_ra_state *state, const vv_real in[8], vv_real out[3]) {{
    vv_real vx = wheel_vx(VV_WHEEL, in);
    out[0] = vx;
    vv_ra_step(state->s, VV_RA_CAR, vx, in[2], in[1], out + 1);
}}
"""
    return header, source
