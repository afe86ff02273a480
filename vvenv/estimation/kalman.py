"""The single-track Kalman filter: the model-based core of vy estimation (``vvenv estimate --model kf``).

A linear Kalman filter of the single-track ("bicycle") model with the steering as its input (Rajamani,
*Vehicle Dynamics and Control*, 2nd ed., section 2.3; Gillespie, *Fundamentals of Vehicle Dynamics*, ch. 6),
written in the textbook's terms (predict / update; F, H, Q, R; Simon, *Optimal State Estimation*, ch. 5).

State x = (vy [m/s], r [rad/s], b [m/s^2]): the CG's lateral velocity (body frame, y left), the yaw rate and the
lateral accelerometer's offset (sensor bias plus g sin(bank) of the road). Input the road-wheel angle
delta = steering-wheel angle / steering ratio; vx [m/s] from the wheels (``wheel_speed.wheel_vx``; the lateral
model is linear given vx). With the linear axles F_yf = C_f alpha_f, F_yr = C_r alpha_r,
alpha_f = delta - (vy + l_f r) / vx, alpha_r = -(vy - l_r r) / vx:

    d/dt [vy, r] = A [vy, r] + B delta,
        A = [[-(C_f + C_r) / (m vx),         -(l_f C_f - l_r C_r) / (m vx) - vx],
             [-(l_f C_f - l_r C_r) / (I_z vx), -(l_f^2 C_f + l_r^2 C_r) / (I_z vx)]],   B = [C_f / m, l_f C_f / I_z],
    db/dt = white noise.

Predict: Phi, Gamma of the zero-order hold from e^([A B; 0 0] dt) (``expm3``: Taylor series with scaling and
squaring), F = blkdiag(Phi, 1), P <- F P F^T + Q, Q = dt diag(q_vy^2, q_r^2, q_bias^2) (white-noise densities
of the model's errors). vx is floored at ``v_floor`` in A (the model's 1/vx).

Update, one scalar measurement at a time (sequential updates with a diagonal R):
    the gyro: z = r, H = [0, 1, 0], R = r_std^2;
    the accelerometer (when ``ay_std`` is set): z = a_y = (F_yf + F_yr) / m + b, H = [A_00, A_01 + vx, 1],
        R = ay_std^2, skipped beyond ``gate`` standard deviations of its innovation (tires past their linear
        range, where the linear model's force is far too large);
    below ``v_min`` the kinematic single-track model (Rajamani section 2.2, no tire slip at parking speeds):
        0 = vy - l_r r, H = [1, -l_r, 0], with a std that grows from 1 mm/s at standstill to infinity at v_min.

The axle stiffnesses C_f, C_r are the vehicle's when the user gives them (``EstimatorVehicle``), else the
prior ``vehicle.START_PER_LOAD`` times each axle's static load (cited there). The same filter runs in numpy
(``SingleTrackKF``, the reference) and in C (``c/single_track_kf.c``, ``CompiledKF``; equal to ~1e-12).
"""

from __future__ import annotations

import ctypes
import math
from dataclasses import astuple, dataclass, fields, replace

import numpy as np

from vvenv.compiler import compile_shared
from vvenv.errors import InvalidParameterError
from vvenv.estimation.c_files import c_file
from vvenv.estimation.vehicle import EstimatorVehicle

COMPILE_FLAGS = ("-std=c99", "-O2", "-ffp-contract=off")  # no FMA: numpy's rounding


@dataclass(frozen=True)
class KalmanTuning:
    """The filter's noise, in the order of the C struct ``vv_tuning``.

    Attributes:
        q_vy: white-noise density of dvy/dt's model error [m/s^2/sqrt(Hz)]: 0.5, the lateral force a linear axle
            model misses in everyday driving (about 0.05 g) and g sin(3 deg) of road bank.
        q_r: of dr/dt's [rad/s^2/sqrt(Hz)]: 0.02, the yaw moment error of the same axle forces over I_z.
        q_bias: random walk of the a_y offset [m/s^2/sqrt(s)]: 0.05, a bank that changes by 0.5 m/s^2 in 100 s.
        r_std: the gyro's noise [rad/s]: 0.01 (0.57 deg/s: an automotive yaw-rate sensor's noise and offset,
            e.g. Bosch SMI/MM series data sheets, +-0.5 deg/s), R = r_std^2.
        ay_std: the accelerometer measurement's std [m/s^2], or 0: not used. Off by default: on both real cars
            of ``../shared/real`` it made vy worse (the measured ablation in docs/real.md); a real a_y lags,
            is biased and is read against the linear tires' force, whose error is already q_vy.
        v_min: [m/s] the kinematic model's upper end: 3 (below it slip angles are noise against the wheels').
        v_floor: [m/s] the dynamic model's speed floor (its 1/vx): 0.5; A's -vx r term keeps the kinematics
            right down to it, which a floor at v_min would not (the model would see 3 m/s at 1 m/s).
        kinematic_std: [m/s] scale of the kinematic vy = l_r r pseudo-measurement's std below v_min: 0.05.
        vy0_std, bias0_std: the start's std of vy [m/s] and b [m/s^2].
        gate: innovation gate of the a_y update [standard deviations].
    """

    q_vy: float = 0.5
    q_r: float = 0.02
    q_bias: float = 0.05
    r_std: float = 0.01
    ay_std: float = 0.0
    v_min: float = 3.0
    v_floor: float = 0.5
    kinematic_std: float = 0.05
    vy0_std: float = 0.3
    bias0_std: float = 0.5
    gate: float = 3.0

    def __post_init__(self):
        for f in fields(self):
            value = getattr(self, f.name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0):
                raise InvalidParameterError(f"KalmanTuning.{f.name} must be finite and >= 0, got {value!r}")
        if self.r_std <= 0 or self.v_min <= 0 or self.v_floor <= 0:
            raise InvalidParameterError("KalmanTuning.r_std, v_min and v_floor must be > 0")


# The textbook filter of ``../shared/real/README.md``: measurements r and a_y, no bias state. That README publishes
# the filter's figures, not its noise; these three are the ones that reproduce all six of its figures (pooled vy
# RMSE, mean NRMS, sideslip RMS on both cars, each within 4 %; a Nelder-Mead search over log q_vy, q_r, ay_std,
# docs/design.md), so the row is that reference filter, not a tuned estimator. Over a 3x3x4 grid of plausible
# values the same filter scores 0.25-0.49 m/s on the race car and 0.036-0.060 on the sedan: a "textbook KF"
# figure means little without its Q and R.
TEXTBOOK = KalmanTuning(q_vy=0.27, q_r=0.044, q_bias=0.0, bias0_std=0.0, ay_std=6.3, gate=0.0)


def axle_stiffness(vehicle: EstimatorVehicle) -> tuple[float, float, bool]:
    """(C_f, C_r) [N/rad] the filter uses and whether they were given (else the per-load prior)."""
    if vehicle.stiffness_given:
        return vehicle.front_axle_stiffness, vehicle.rear_axle_stiffness, True
    c_f, c_r = vehicle.prior_stiffness
    return c_f, c_r, False


def expm3(m: list[float]) -> list[float]:
    """e^M of a 3x3 matrix (row-major list): the Taylor series to order 8 after scaling M below 0.25 / 3 in its
    largest element, squared back (as the C's ``expm3``, operation for operation)."""
    norm = max(abs(v) for v in m)
    scale, squarings = 1.0, 0
    while norm * 3.0 * scale > 0.25:
        scale *= 0.5
        squarings += 1
    a = [v * scale for v in m]
    e = [1.0 if i % 4 == 0 else 0.0 for i in range(9)]
    t = list(e)
    for k in range(1, 9):
        t = [v / k for v in _matmul(t, a)]
        e = [x + y for x, y in zip(e, t, strict=True)]
    for _ in range(squarings):
        e = _matmul(e, e)
    return e


def _matmul(a: list[float], b: list[float]) -> list[float]:
    out = []
    for i in range(3):
        for j in range(3):
            s = 0.0
            for k in range(3):
                s += a[3 * i + k] * b[3 * k + j]
            out.append(s)
    return out


class _FilterCar:
    """What both implementations of the filter hold: ``vehicle`` (``EstimatorVehicle``), ``tuning``, ``dt`` [s],
    ``stiffness`` (C_f, C_r) [N/rad] and whether it was ``given``."""

    def __init__(self, vehicle, tuning: KalmanTuning | None = None, rate_hz: float = 100.0):
        self.vehicle = EstimatorVehicle.load(vehicle)
        self.tuning = tuning or KalmanTuning()
        self.dt = 1.0 / rate_hz
        c_f, c_r, self.given = axle_stiffness(self.vehicle)
        self.stiffness = (c_f, c_r)


class SingleTrackKF(_FilterCar):
    """The filter of the module docstring, in numpy floats (the reference of the C step).

    Args:
        vehicle: an ``EstimatorVehicle`` (or what ``EstimatorVehicle.load`` takes).
        tuning: a ``KalmanTuning``.
        rate_hz: the sample rate [Hz].

    ``x`` = [vy, r, b], ``P`` its covariance (3x3 row-major list); ``stiffness`` (C_f, C_r) [N/rad].
    """

    def __init__(self, vehicle, tuning: KalmanTuning | None = None, rate_hz: float = 100.0):
        super().__init__(vehicle, tuning, rate_hz)
        self.reset()

    def reset(self, r0: float = 0.0) -> None:
        """A new log: vy = 0, b = 0, r = r0 [rad/s], with the tuning's start std."""
        t = self.tuning
        self.x = [0.0, r0, 0.0]
        self.P = [t.vy0_std**2, 0.0, 0.0, 0.0, t.r_std**2, 0.0, 0.0, 0.0, t.bias0_std**2]

    def predict(self, vx: float, delta: float) -> tuple[float, float, float]:
        """Propagate x and P over one sample; returns A_00, A_01 (the a_y measurement's H) and vx as used."""
        v_ = self.vehicle
        m, iz, lf, lr = v_.mass, v_.yaw_inertia, v_.lf, v_.lr
        cf, cr = self.stiffness
        t, dt = self.tuning, self.dt
        v = max(vx, t.v_floor)
        a00, a01 = -(cf + cr) / (m * v), -(lf * cf - lr * cr) / (m * v) - v
        a10, a11 = -(lf * cf - lr * cr) / (iz * v), -(lf * lf * cf + lr * lr * cr) / (iz * v)
        b0, b1 = cf / m, lf * cf / iz
        e = expm3([a00 * dt, a01 * dt, b0 * dt, a10 * dt, a11 * dt, b1 * dt, 0.0, 0.0, 0.0])
        x = self.x
        vy = e[0] * x[0] + e[1] * x[1] + e[2] * delta
        r = e[3] * x[0] + e[4] * x[1] + e[5] * delta
        x[0], x[1] = vy, r
        f = [e[0], e[1], 0.0, e[3], e[4], 0.0, 0.0, 0.0, 1.0]
        ft = [f[3 * (i % 3) + i // 3] for i in range(9)]
        p = _matmul(_matmul(f, self.P), ft)
        p[0] += t.q_vy * t.q_vy * dt
        p[4] += t.q_r * t.q_r * dt
        p[8] += t.q_bias * t.q_bias * dt
        self.P = p
        return a00, a01, v

    def update(self, h: tuple[float, float, float], innovation: float, var: float, gate: float = 0.0) -> bool:
        """One scalar measurement with H = ``h``, z - H x = ``innovation``, R = ``var``; skipped (False) beyond
        ``gate`` standard deviations of the innovation (0: never)."""
        p, x = self.P, self.x
        ph = []
        s = var
        for i in range(3):
            a = 0.0
            for j in range(3):
                a += p[3 * i + j] * h[j]
            ph.append(a)
            s += h[i] * a
        if gate > 0.0 and innovation * innovation > gate * gate * s:
            return False
        for i in range(3):
            x[i] += ph[i] / s * innovation
        for i in range(3):
            for j in range(3):
                p[3 * i + j] -= ph[i] * ph[j] / s
        return True

    def step(self, vx: float, steering_wheel_angle: float, r: float, ay: float) -> tuple[float, float]:
        """(vy [m/s], its std [m/s]) after this sample's vx [m/s], steering-wheel angle [rad], r [rad/s] and
        a_y [m/s^2]."""
        t, lr = self.tuning, self.vehicle.lr
        delta = steering_wheel_angle / self.vehicle.steering_ratio
        a00, a01, v = self.predict(vx, delta)
        self.update((0.0, 1.0, 0.0), r - self.x[1], t.r_std * t.r_std)
        if t.ay_std > 0.0:
            x = self.x
            predicted = a00 * x[0] + (a01 + v) * x[1] + self.stiffness[0] / self.vehicle.mass * delta + x[2]
            self.update((a00, a01 + v, 1.0), ay - predicted, t.ay_std * t.ay_std, t.gate)
        if vx < t.v_min:
            w = max(vx, 0.0) / t.v_min
            sd = t.kinematic_std * w / (1.0 - w + 1e-9) + 1e-3
            self.update((1.0, -lr, 0.0), -(self.x[0] - lr * self.x[1]), sd * sd)
        return self.x[0], math.sqrt(max(self.P[0], 0.0))


class _Car(ctypes.Structure):
    _fields_ = [(n, ctypes.c_double) for n in ("mass", "yaw_inertia", "lf", "lr", "steering_ratio", "tire_radius",
                                                "c_front", "c_rear")]  # fmt: skip


class _Tuning(ctypes.Structure):
    _fields_ = [(f.name, ctypes.c_double) for f in fields(KalmanTuning)]


class CompiledKF(_FilterCar):
    """``SingleTrackKF`` as compiled C (``c/single_track_kf.c``): ``run`` filters a whole log in one call."""

    _library = None

    def __init__(self, vehicle, tuning: KalmanTuning | None = None, rate_hz: float = 100.0):
        super().__init__(vehicle, tuning, rate_hz)
        c_f, c_r = self.stiffness
        if CompiledKF._library is None:
            path = compile_shared("single_track_kf", c_file("single_track_kf.c"), COMPILE_FLAGS)
            lib = ctypes.CDLL(str(path))
            lib.vv_kf_size.restype = ctypes.c_ulong
            lib.vv_kf_reset.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_double]
            real_p = ctypes.POINTER(ctypes.c_double)
            lib.vv_kf_run.argtypes = [ctypes.c_void_p] * 3 + [ctypes.c_long, real_p, ctypes.c_double, real_p]
            lib.vv_kf_step.argtypes = [ctypes.c_void_p] * 3 + [ctypes.c_double] * 5 + [real_p]
            lib.vv_kf_step.restype = None
            CompiledKF._library = lib
        self._lib = lib = CompiledKF._library
        v = self.vehicle
        self._car = _Car(v.mass, v.yaw_inertia, v.lf, v.lr, v.steering_ratio, v.tire_radius, c_f, c_r)
        self._tuning = _Tuning(*astuple(self.tuning))
        self._state = (ctypes.c_double * -(-int(lib.vv_kf_size()) // 8))()
        self._out = (ctypes.c_double * 2)()
        self.reset()

    def reset(self, r0: float = 0.0) -> None:
        """A new log (as ``SingleTrackKF.reset``)."""
        self._lib.vv_kf_reset(ctypes.byref(self._state), ctypes.byref(self._tuning), r0)

    def step(self, vx: float, steering_wheel_angle: float, r: float, ay: float) -> tuple[float, float]:
        """One sample (as ``SingleTrackKF.step``): the C's own step, one ctypes call."""
        self._lib.vv_kf_step(ctypes.byref(self._state), ctypes.byref(self._car), ctypes.byref(self._tuning),
                             vx, steering_wheel_angle, r, ay, self.dt, self._out)  # fmt: skip
        return self._out[0], self._out[1]

    def run(self, vx, steering_wheel_angle, r, ay) -> tuple[np.ndarray, np.ndarray]:
        """(vy, vy_std) [m/s] per sample of the arrays vx [m/s], steering-wheel angle [rad], r [rad/s], a_y
        [m/s^2], continuing from the current state."""
        rows = np.ascontiguousarray(np.stack([vx, steering_wheel_angle, r, ay], axis=1), dtype=np.float64)
        if not np.isfinite(rows).all():
            bad = int(np.flatnonzero(~np.isfinite(rows).all(axis=1))[0])
            raise InvalidParameterError(f"non-finite input in sample {bad}: {rows[bad]}")
        out = np.empty((len(rows), 2))
        real_p = ctypes.POINTER(ctypes.c_double)
        self._lib.vv_kf_run(
            ctypes.byref(self._state), ctypes.byref(self._car), ctypes.byref(self._tuning), len(rows),
            rows.ctypes.data_as(real_p), self.dt, out.ctypes.data_as(real_p),
        )  # fmt: skip
        return out[:, 0], out[:, 1]


def with_stiffness(vehicle, front: float, rear: float) -> EstimatorVehicle:
    """``vehicle`` with the axle stiffnesses [N/rad] given."""
    return replace(EstimatorVehicle.load(vehicle), front_axle_stiffness=front, rear_axle_stiffness=rear)
