"""The model-based baseline (OBS): an extended Kalman filter (EKF) of vx, vy, the standard of the field.

The EKF sideslip / velocity estimators of the literature (e.g. Best, Gordon & Dixon 2000; Wenzel et al. 2006;
the survey of Chindamo, Lenzo & Gadola 2018) fuse the IMU kinematics with the wheel speeds and a single-track
tire model. This one, causal, at the sample rate dt = 1 / rate_hz:

State x = [vx, vy] [m/s] at the CG, body frame (x forward, y left); P its covariance.

Prediction (IMU kinematics; a_x, a_y the accelerometer, r the gyro), forward Euler:
    dvx/dt = a_x + r vy,   dvy/dt = a_y - r vx,   F = I + dt [[0, r], [-r, 0]],
    Q = dt diag(q_vx^2, q_vy^2) (white-noise densities of the two derivatives, ``ObserverTuning``).

Update (a), the wheel speeds, while the wheels roll without slipping: z_i = R_eff omega_i [m/s] with
    h_i(x) = (vx - s_i (T_i / 2) r) cos(delta_i) + (vy + l_i r) sin(delta_i),
s_i = +1 left / -1 right (``SIDE``), T_i the wheel's axle track, delta_i the road-wheel angle (delta for the
front wheels, 0 for the rear), l_i = l_f for the front wheels, 0 for the rear (the wheel's own velocity along its
heading; with delta = 0 this is vx = R_eff omega_i + s_i (T_i / 2) r, the wheel velocity moved to the CG),
H_i = [cos delta_i, sin delta_i], R = sigma_wheel^2. A wheel is used only when its acceleration agrees with a_x
(|d(R_eff omega_i)/dt - a_x| below ``mismatch``, the derivative over 0.1 s: spikes, spin-up, locking). While
the usable wheels' CG velocities spread by less than ``spread`` they are trusted: the two wheels of an axle
share H, so each pair enters as one measurement of its mean with R / 2 (the same posterior as two updates).
When they spread more (one axle spinning or braking-slipping), each usable wheel enters alone and only if its
innovation is within ``gate`` standard deviations (the wheels that agree with the prediction); the prediction's
covariance grows while no wheel is taken, so the gate reopens.

Update (b), the lateral-acceleration pseudo-measurement of the linear single-track model (Gillespie,
*Fundamentals of Vehicle Dynamics*, ch. 6; Rajamani, *Vehicle Dynamics and Control*, ch. 2):
    a_y = (C_f (delta - (vy + l_f r) / vx) + C_r (l_r r - vy) / vx) / m,   delta = swa / steering_ratio,
linearised at the current estimate (EKF Jacobian dh/dvx = (C_f (vy + l_f r) + C_r (vy - l_r r)) / (m vx^2),
dh/dvy = -(C_f + C_r) / (m vx)), R = sigma_ay^2, skipped when its innovation exceeds ``gate`` standard
deviations (the tires saturate beyond the linear range, where the linear model's a_y is far too large and would
drive vy the wrong way). Below ``MIN_LATERAL_SPEED`` (2 m/s) it is skipped: the slip angles are undefined at
standstill and the model's 1/vx blows up. There update (c), the kinematic single-track model (Rajamani ch. 2:
no tire slip at parking speeds), takes its place: 0 = vx l_r tan(delta) / L - vy, R = ``KINEMATIC_STD``^2,
which holds vy at 0 at standstill (otherwise the accelerometer's bias would integrate into it).

The start: vx from the wheel speeds of the first sample, vy = 0.

What the filter is given, C_f and C_r [N/rad] of the two axles, in two variants:
- :func:`true_stiffness`: the car's real dry effective axle stiffness (tires with compliance steer), an upper
  bound; even then the filter does not know the road surface (it keeps the dry values on snow).
- :func:`identify_stiffness`: what a vehicle team can identify from its own test driving without a sideslip
  sensor: C_f, C_r of the single-track model fitted to the gyro's yaw rate in the linear range.

The noise densities, the slip thresholds and the gate (``ObserverTuning``) are tuned on training episodes by a
small grid search on NRMS (:func:`tune_ekf`), so it is a fair baseline.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import asdict, dataclass

import numpy as np
from scipy.optimize import least_squares

from train.features import SIDE, WHEELS, EpisodeSignals
from vvenv.simulator.analysis import effective_axle_stiffness
from vvenv.simulator.vehicles import vehicle_from_dict

G = 9.81  # [m/s^2]
MIN_LATERAL_SPEED = 2.0  # [m/s]: below it the single-track pseudo-measurement is skipped (slip angles undefined)
KINEMATIC_STD = 0.05  # [m/s]: std of the kinematic single-track vy below MIN_LATERAL_SPEED (no tire slip)
SERIES_TOLERANCE = (3e-4, 1e-3)  # discrete_single_track against expm: |Phi error| [-], |Gamma error| / |Gamma|
MISMATCH_WINDOW = 0.1  # [s]: the wheel accelerations of the slip test are differences over this window
INITIAL_STD = (0.5, 0.3)  # [m/s]: std of the initial vx (wheel speeds) and vy (0) estimates
STIFFNESS_PER_LOAD_DEG = 0.19  # start of the identification: cornering stiffness per newton of load [1/deg]
IDENTIFY_MIN_SPEED = 5.0  # [m/s]: identification samples are above this wheel-speed vx ...
IDENTIFY_MAX_AY = 4.0  # [m/s^2]: ... and below this |a_y| (0.4 g: the linear range for mu_dry ~ 1, not known)


@dataclass(frozen=True)
class ObserverTuning:
    """The EKF's noise and the wheel-slip thresholds.

    Attributes:
        q_vx, q_vy: white-noise densities of the vx and vy derivatives (the prediction's error: accelerometer
            noise, bias, gravity on grades and roll) [m/s^2 / sqrt(Hz) = m/s^(3/2)]; Q = dt diag(q_vx^2, q_vy^2).
        sigma_wheel: std of one wheel-speed velocity measurement R_eff omega_i [m/s].
        sigma_ay: std of the single-track lateral-acceleration pseudo-measurement (model error included) [m/s^2].
        spread: while the usable wheels' velocities at the CG spread (max - min) by less than this [m/s] they
            are all taken; beyond it (slip) each is taken only when it agrees with the prediction (``gate``).
        mismatch: a wheel's update is skipped when its acceleration differs from a_x by more than this [m/s^2].
        gate: innovation gate [std of the innovation, -]: the lateral update, and a wheel's update while the
            wheels disagree, are skipped when the innovation exceeds gate sqrt(S) (tire saturation, slip).
    """

    q_vx: float = 0.5
    q_vy: float = 0.1
    sigma_wheel: float = 0.1
    sigma_ay: float = 0.3
    spread: float = 0.3
    mismatch: float = 1.5
    gate: float = 3.0

    def __post_init__(self):
        for name, value in asdict(self).items():
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"ObserverTuning.{name} must be finite and > 0, got {value}")


def _geometry(v: dict):
    """Per wheel (in ``WHEELS`` order): side sign, half track [m], whether it is a front (steered) wheel."""
    half_track = np.array([v["track_front"], v["track_front"], v["track_rear"], v["track_rear"]]) / 2.0
    front = np.array([w.startswith("f") for w in WHEELS])
    return np.asarray(SIDE, dtype=float), half_track, front


def _wheel_measurements(s: EpisodeSignals, tuning: ObserverTuning, rate_hz: float):
    """The state-independent part of the wheel updates, vectorised over the episode. Returns per wheel y_i =
    z_i - c_i (z_i = R_eff omega_i, h_i = H_i x + c_i) and whether it passes the acceleration test, per sample
    whether the usable wheels agree (spread) and per axle the mean y of its usable wheels and their count (0,
    1, 2); the road-wheel angle with its cos and sin; the first sample's wheel vx."""
    v = s.vehicle
    side, half_track, front = _geometry(v)
    delta = np.asarray(s.swa, dtype=float) / v["steering_ratio"]
    cos_d, sin_d = np.cos(delta), np.sin(delta)
    r = np.asarray(s.r, dtype=float)
    z = v["tire_radius"] * np.asarray(s.omega, dtype=float)  # (n, 4)
    # front: H = [cos d, sin d], c = -s (T/2) r cos d + l_f r sin d; rear: H = [1, 0], c = -s (T/2) r
    c = -side * half_track * r[:, None]
    c[:, front] = c[:, front] * cos_d[:, None] + (v["lf"] * r * sin_d)[:, None]
    y = z - c
    vx_equiv = y.copy()
    vx_equiv[:, front] /= cos_d[:, None]  # each wheel's vx at the CG (its sin(delta) vy term left out: small)
    lag = max(1, int(round(MISMATCH_WINDOW * rate_hz)))
    accel = np.zeros_like(z)
    if len(z) > lag:
        accel[lag:] = (vx_equiv[lag:] - vx_equiv[:-lag]) * (rate_hz / lag)
    usable = np.abs(accel - np.asarray(s.ax, dtype=float)[:, None]) < tuning.mismatch
    spread = np.where(usable, vx_equiv, -np.inf).max(axis=1) - np.where(usable, vx_equiv, np.inf).min(axis=1)
    agree = usable.any(axis=1) & (spread < tuning.spread)
    axles = []
    for cols in (np.flatnonzero(front), np.flatnonzero(~front)):  # front axle, rear axle
        count = usable[:, cols].sum(axis=1)
        mean = np.where(count > 0, (y[:, cols] * usable[:, cols]).sum(axis=1) / np.maximum(count, 1), 0.0)
        axles.append((mean, count))
    start_vx = float(np.mean(vx_equiv[0])) if len(z) else 0.0
    return y, usable, agree, axles, (delta, cos_d, sin_d), start_vx


def _update(x: list, h0: float, h1: float, e: float, noise: float, gate2: float) -> None:
    """One scalar EKF update of x = [vx, vy, P00, P01, P11] in place: H = [h0, h1], innovation e, measurement
    variance ``noise``; skipped when e^2 > gate2 S (S = H P H' + noise, the innovation variance)."""
    ph0, ph1 = x[2] * h0 + x[3] * h1, x[3] * h0 + x[4] * h1
    var = h0 * ph0 + h1 * ph1 + noise
    if e * e > gate2 * var:
        return
    k0, k1 = ph0 / var, ph1 / var
    x[0] += k0 * e
    x[1] += k1 * e
    x[2] -= k0 * ph0
    x[3] -= k0 * ph1
    x[4] -= k1 * ph1


def run_ekf(
    s: EpisodeSignals, stiffness: tuple[float, float], tuning: ObserverTuning, rate_hz: float = 100.0
) -> tuple[np.ndarray, np.ndarray]:
    """vx, vy estimates [m/s] of one episode (causal: sample k uses samples 0..k only); ``stiffness``: the
    front and rear axle cornering stiffness C_f, C_r [N/rad] of the single-track pseudo-measurement."""
    v = s.vehicle
    c_f, c_r = (float(c) for c in stiffness)
    m, lf, lr = float(v["mass"]), float(v["lf"]), float(v["lr"])
    dt = 1.0 / rate_hz
    n = len(s.ax)
    y, usable, agree, ((y_f, n_f), (y_r, n_r)), (delta, cos_d, sin_d), vx0 = _wheel_measurements(s, tuning, rate_hz)
    qx, qy = tuning.q_vx**2 * dt, tuning.q_vy**2 * dt
    r_wheel, r_ay, gate2 = tuning.sigma_wheel**2, tuning.sigma_ay**2, tuning.gate**2
    kinematic, r_kinematic = lr / (lf + lr), KINEMATIC_STD**2
    front = [w.startswith("f") for w in WHEELS]
    x = [vx0, 0.0, INITIAL_STD[0] ** 2, 0.0, INITIAL_STD[1] ** 2]  # vx, vy, P00, P01, P11
    out_x, out_y = np.empty(n), np.empty(n)
    columns = (s.ax, s.ay, s.r, delta, cos_d, sin_d, agree, y_f, n_f, y_r, n_r, y, usable)
    rows = zip(*(np.asarray(col).tolist() for col in columns), strict=True)
    for k, (ax, ay, r, d, cd, sd, ok, yf, nf, yr, nr, yk, uk) in enumerate(rows):
        vx, vy, p00, p01, p11 = x
        if k:  # predict (the first sample is the start): F = I + dt [[0, r], [-r, 0]]
            a = dt * r
            vx, vy = vx + dt * (ax + r * vy), vy + dt * (ay - r * vx)
            p00, p01, p11 = (
                p00 + 2.0 * a * p01 + a * a * p11 + qx,
                p01 + a * (p11 - p00) - a * a * p01,
                p11 - 2.0 * a * p01 + a * a * p00 + qy,
            )
        if ok:  # (a) the usable wheels agree: each axle's pair as one measurement of its mean (no gate)
            if nf:  # H = [cos d, sin d] (the scalar update of _update, inlined: the hot path)
                ph0, ph1 = p00 * cd + p01 * sd, p01 * cd + p11 * sd
                var = cd * ph0 + sd * ph1 + r_wheel / nf
                e = (yf - cd * vx - sd * vy) / var
                vx, vy = vx + ph0 * e, vy + ph1 * e
                p00, p01, p11 = p00 - ph0 * ph0 / var, p01 - ph0 * ph1 / var, p11 - ph1 * ph1 / var
            if nr:  # H = [1, 0]
                var = p00 + r_wheel / nr
                e = (yr - vx) / var
                vx, vy = vx + p00 * e, vy + p01 * e
                p00, p01, p11 = p00 - p00 * p00 / var, p01 - p00 * p01 / var, p11 - p01 * p01 / var
            x[:] = vx, vy, p00, p01, p11
        else:  # (a) they do not (slip): each usable wheel alone, gated against the prediction
            x[:] = vx, vy, p00, p01, p11
            for i in range(4):
                if uk[i]:
                    h0, h1 = (cd, sd) if front[i] else (1.0, 0.0)
                    _update(x, h0, h1, yk[i] - h0 * x[0] - h1 * x[1], r_wheel, gate2)
            vx, vy = x[0], x[1]
        if vx > MIN_LATERAL_SPEED:  # (b) single-track a_y, linearised at the current estimate, gated (saturation)
            front_slip = (vy + lf * r) / vx
            h = (c_f * (d - front_slip) + c_r * (lr * r - vy) / vx) / m
            h0 = (c_f * front_slip + c_r * (vy - lr * r) / vx) / (m * vx)
            _update(x, h0, -(c_f + c_r) / (m * vx), ay - h, r_ay, gate2)
        else:  # (c) slower: the kinematic single-track model, 0 = vx l_r tan(delta) / L - vy (standstill: vy = 0)
            h0 = kinematic * math.tan(d)
            _update(x, h0, -1.0, -(h0 * vx - vy), r_kinematic, math.inf)
        out_x[k], out_y[k] = x[0], x[1]
    return out_x, out_y


def true_stiffness(vehicle: dict) -> tuple[float, float]:
    """The car's real dry effective axle cornering stiffness C_f', C_r' [N/rad] (compliance steer included):
    the upper-bound variant of the observer, which still never knows the road surface."""
    c_f, c_r = effective_axle_stiffness(vehicle_from_dict(vehicle), "dry")
    return float(c_f), float(c_r)


def discrete_single_track(stiffness, v: dict, vx: np.ndarray, dt: float):
    """Per sample, the single-track model x' = A(vx) x + B delta (x = [vy, r]) discretised with the series of
    the matrix exponential to third order: Phi = I + A dt + A^2 dt^2 / 2 + A^3 dt^3 / 6, Gamma = (I dt +
    A dt^2 / 2 + A^2 dt^3 / 6) B. Returns the entries of Phi (4 arrays), of Gamma (2 arrays) and of A, B.

    Why a series and not ``scipy.linalg.expm`` of [[A, B], [0, 0]] dt (exact): A changes with vx at every sample
    and the stiffness fit evaluates the model tens of times on some 10^4 samples per car; expm costs 0.1 ms per
    3 x 3 matrix called one by one (6 ms batched, scipy 1.17, 2-core VM): minutes per car against milliseconds.
    The series agrees with expm within ``SERIES_TOLERANCE`` on every catalog car at 5-60 m/s at 100 Hz
    (tests/test_observer.py), the largest where |A dt| is largest (5 m/s)."""
    c_f, c_r = stiffness
    m, iz, lf, lr = v["mass"], v["yaw_inertia"], v["lf"], v["lr"]
    a00 = -(c_f + c_r) / (m * vx)
    a01 = (c_r * lr - c_f * lf) / (m * vx) - vx
    a10 = (c_r * lr - c_f * lf) / (iz * vx)
    a11 = -(c_f * lf * lf + c_r * lr * lr) / (iz * vx)
    b0, b1 = c_f / m, c_f * lf / iz
    # M = A dt; S = I + M/2 + M^2/6 (so Phi = I + M S, Gamma = dt S B; S to 2nd order gives Phi to 3rd)
    m00, m01, m10, m11 = a00 * dt, a01 * dt, a10 * dt, a11 * dt
    q00, q01 = m00 * m00 + m01 * m10, m00 * m01 + m01 * m11
    q10, q11 = m10 * m00 + m11 * m10, m10 * m01 + m11 * m11
    s00, s01 = 1.0 + m00 / 2 + q00 / 6, m01 / 2 + q01 / 6
    s10, s11 = m10 / 2 + q10 / 6, 1.0 + m11 / 2 + q11 / 6
    phi = (1.0 + m00 * s00 + m01 * s10, m00 * s01 + m01 * s11, m10 * s00 + m11 * s10, 1.0 + m10 * s01 + m11 * s11)
    gamma = (dt * (s00 * b0 + s01 * b1), dt * (s10 * b0 + s11 * b1))
    return phi, gamma, (a00, a01, a10, a11, b0, b1)


def _segments(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, stop) of the runs of True in ``mask``."""
    edges = np.diff(np.r_[0, mask.astype(np.int8), 0])
    return list(zip(np.flatnonzero(edges == 1).tolist(), np.flatnonzero(edges == -1).tolist(), strict=True))


def _simulate_yaw_rate(stiffness, v: dict, vx: np.ndarray, delta: np.ndarray, dt: float) -> np.ndarray:
    """The single-track model's yaw rate [rad/s] driven by ``delta`` at the speed ``vx`` (> 0 throughout),
    from the steady state of the first sample."""
    phi, gamma, (a00, a01, a10, a11, b0, b1) = discrete_single_track(stiffness, v, vx, dt)
    det = a00[0] * a11[0] - a01[0] * a10[0]
    if abs(det) > 1e-9:  # x0 = -A^-1 B delta0 (straight: 0)
        vy = -(a11[0] * b0 - a01[0] * b1) * delta[0] / det
        r = -(-a10[0] * b0 + a00[0] * b1) * delta[0] / det
    else:
        vy = r = 0.0
    out = np.empty(len(vx))
    held = np.r_[0.5 * (delta[:-1] + delta[1:]), delta[-1:]]  # the mean over each step (offline: not causal)
    rows = zip(*(x.tolist() for x in (*phi, *gamma, held)), strict=True)
    for k, (f00, f01, f10, f11, g0, g1, d) in enumerate(rows):
        out[k] = r
        vy, r = f00 * vy + f01 * r + g0 * d, f10 * vy + f11 * r + g1 * d
    return out


def identify_stiffness(signals: list[EpisodeSignals], rate_hz: float = 100.0) -> tuple[float, float]:
    """C_f, C_r [N/rad] of the linear single-track model identified from one car's own sensor signals of
    ordinary test driving (no sideslip sensor): the model's yaw rate, simulated from the measured road-wheel
    angle delta = swa / steering_ratio at the wheel-speed vx (mean of R_eff omega_i), fitted to the gyro's r in
    least squares (in log stiffness, from 0.19 /deg per newton of static axle load). Only the runs of samples
    with vx > 5 m/s are simulated (each from the model's steady state at its first sample), and only samples
    with |a_y| < 4 m/s^2 count (the linear range; the road's mu is not known, 0.4 g is safe on dry asphalt).
    ``signals``: that car's dry step-steer / sine-steer episodes. Raises ValueError without usable samples, for
    episodes of different cars and when the fit does not converge inside a factor 20 of the start."""
    if not signals:
        raise ValueError("identify_stiffness needs at least one episode")
    v = signals[0].vehicle
    keys = ("mass", "yaw_inertia", "lf", "lr", "steering_ratio", "tire_radius")
    if any(s.vehicle[k] != v[k] for s in signals for k in keys):
        raise ValueError("identify_stiffness fits one car: the episodes' vehicle parameters differ")
    dt = 1.0 / rate_hz
    pieces = []  # (vx, delta, r_measured, weight mask) per run of samples above the speed
    for s in signals:
        vx = v["tire_radius"] * np.asarray(s.omega, dtype=float).mean(axis=1)
        delta = np.asarray(s.swa, dtype=float) / v["steering_ratio"]
        fast = vx > IDENTIFY_MIN_SPEED
        linear = np.abs(np.asarray(s.ay, dtype=float)) < IDENTIFY_MAX_AY
        for start, stop in _segments(fast):
            used = linear[start:stop]
            if stop - start >= 10 and used.any():
                pieces.append((vx[start:stop], delta[start:stop], np.asarray(s.r, dtype=float)[start:stop], used))
    if not pieces:
        raise ValueError(
            f"no identification samples: none of {len(signals)} episodes has vx > {IDENTIFY_MIN_SPEED} m/s "
            f"with |a_y| < {IDENTIFY_MAX_AY} m/s^2"
        )
    steer = max(float(np.max(np.abs(d[u]))) for _, d, _, u in pieces)
    if steer < 1e-4:
        raise ValueError("no steering in the identification episodes: the stiffness is not identifiable")
    wheelbase = v["lf"] + v["lr"]
    per_rad = STIFFNESS_PER_LOAD_DEG * 180.0 / math.pi
    start = np.log([per_rad * v["mass"] * G * v["lr"] / wheelbase, per_rad * v["mass"] * G * v["lf"] / wheelbase])

    def residuals(log_c):
        c = np.exp(log_c)
        return np.concatenate([(_simulate_yaw_rate(c, v, x, d, dt) - r)[u] for x, d, r, u in pieces])

    lower, upper = start - 3.0, start + 3.0  # a factor 20 either way
    fit = least_squares(residuals, start, diff_step=1e-4, bounds=(lower, upper))
    if not fit.success or np.any(np.isclose(fit.x, lower) | np.isclose(fit.x, upper)):
        raise ValueError(f"the stiffness fit did not converge inside its bounds: {np.exp(fit.x)} N/rad ({fit.message})")
    c_f, c_r = np.exp(fit.x)
    return float(c_f), float(c_r)


TUNING_GRID = {  # ObserverTuning fields (comma: varied together) -> values; 18 points, the rest at the defaults
    "q_vy": (0.03, 0.1, 0.4),
    "sigma_ay": (0.1, 0.3, 1.0),
    "spread,mismatch": ((0.3, 1.5), (1.0, 4.0)),
}


def tune_ekf(
    signals: list[EpisodeSignals], stiffnesses: list[tuple[float, float]], score, grid: dict | None = None
) -> tuple[ObserverTuning, dict]:
    """Grid search of the EKF tuning on training episodes (``grid``, by default ``TUNING_GRID``: 18 points,
    the other fields at their defaults): the least mean of score(vx) + score(vy) over the scorable episodes;
    ``stiffnesses[i]`` is the (C_f, C_r) the filter is given for ``signals[i]``; ``score(y_true, y_hat)``, e.g.
    ``vvenv.estimation.metrics.nrms``. sigma_wheel stays at its default: a Kalman filter is unchanged when Q and R
    scale together, so only the ratios are tuned (q_vx barely matters: the wheels pin vx).

    An episode whose score is undefined for its own truth (nrms: a peak below ``MIN_PEAK``, e.g. vy of a
    straight run or a car at standstill) is left out of every grid point alike and counted (``unscored``); with
    no scorable episode the search refuses (``ValueError``). A non-finite score of a scorable episode is an
    error (``ValueError``), never skipped. The report (plain JSON): the grid, every point's tuning and score,
    the best and its score, and the episode counts."""
    grid = TUNING_GRID if grid is None else grid
    if len(stiffnesses) != len(signals):
        raise ValueError(f"{len(signals)} episodes but {len(stiffnesses)} stiffnesses")
    scorable = [i for i, s in enumerate(signals) if all(math.isfinite(score(t, t)) for t in s.truth)]
    if not scorable:
        raise ValueError(f"no tuning episode has a defined score of vx and vy ({len(signals)} episodes)")
    names = [key.split(",") for key in grid]
    points, best, best_score = [], None, math.inf
    for values in itertools.product(*grid.values()):
        fields = {}
        for keys, value in zip(names, values, strict=True):
            fields.update(zip(keys, value, strict=True) if len(keys) > 1 else {keys[0]: value})
        tuning = ObserverTuning(**fields)
        errors = []
        for i in scorable:
            s = signals[i]
            vx_hat, vy_hat = run_ekf(s, stiffnesses[i], tuning)
            vx, vy = s.truth  # the unfiltered truth, as every score (vvenv.estimation.metrics)
            errors.append(score(vx, vx_hat) + score(vy, vy_hat))
        if not np.isfinite(errors).all():
            raise ValueError(f"non-finite score of a scorable episode with {tuning}")
        value = float(np.mean(errors))
        points.append({"tuning": asdict(tuning), "score": value})
        if value < best_score:
            best, best_score = tuning, value
    report = {
        "grid": {k: [list(x) if isinstance(x, tuple) else x for x in vals] for k, vals in grid.items()},
        "points": points,
        "best": asdict(best),
        "best_score": best_score,
        "episodes": len(signals),
        "scored": len(scorable),
        "unscored": len(signals) - len(scorable),
    }
    return best, report
