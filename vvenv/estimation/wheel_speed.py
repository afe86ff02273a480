"""vx from the four wheel speeds: each wheel's speed carried to the centre of gravity, then their median
(the filters' vx: ``FilterEstimator``, the C and ONNX exports).

A wheel turning at omega [rad/s] on its effective rolling radius R_eff rolls at R_eff omega along its heading.
Rigid-body kinematics of the single-track body (Rajamani, *Vehicle Dynamics and Control*, 2nd ed., section 2.2;
body frame, x forward, y left, yaw rate r): a wheel at (x_i, y_i) from the CG moves at (vx - r y_i, vy + r x_i),
so

    rear wheels (unsteered, x_i = -l_r, y_i = +-t_r / 2):  vx = R_eff omega_i +- r t_r / 2   (left +, right -),
    front wheels (steered by delta = steering-wheel angle / steering ratio, x_i = l_f):
        R_eff omega_i = (vx -+ r t_f / 2) cos delta + (vy + l_f r) sin delta,
        vx = (R_eff omega_i - L r sin delta) / cos delta +- r t_f / 2,

with vy + l_f r = L r, the kinematic single-track's front-axle lateral speed (vy = l_r r; the error of that
assumption enters only through sin delta). Free-rolling wheels then give vx four times; a driven wheel reads
high (traction slip), a braked one low, a wheel whose radius is off by a few per cent reads off in proportion.
The median of the four (the mean of the middle two, written (sum - max - min) / 2 so that numpy, C and ONNX do
the same operations) ignores the one or two wheels that slip most, whichever axle is driven or braked, without
knowing the drive layout. Measured on the simulated campaigns against the four wheels' mean and the undriven
axle's mean, and on the real cars' free-rolling wheels (docs/design.md).
"""

from __future__ import annotations

import numpy as np

from vvenv.estimation.vehicle import EstimatorVehicle

STEER_LIMIT = 1.2  # [rad] road-wheel angle beyond any car's lock: cos delta stays well away from 0


def wheel_vx(omega, steering_wheel_angle, yaw_rate, vehicle: EstimatorVehicle) -> np.ndarray:
    """vx [m/s] of the CG from the wheel speeds ``omega`` [rad/s] (last axis fl, fr, rl, rr), the steering-wheel
    angle [rad] and the yaw rate [rad/s] (arrays of one length, or scalars), for ``vehicle``: the median of
    ``wheels_at_cg``."""
    return _median(*wheels_at_cg(omega, steering_wheel_angle, yaw_rate, vehicle), np.maximum, np.minimum)


def wheel_vx_sample(omega, steering_wheel_angle: float, yaw_rate: float, vehicle: EstimatorVehicle) -> float:
    """``wheel_vx`` of one sample in Python floats (the envs' step, without arrays' overhead): the same operations
    in the same order, numpy's sine and cosine, so the same bits (tested). ``omega``: 4 floats [rad/s]."""
    w = [x * vehicle.tire_radius for x in omega]
    delta = min(max(steering_wheel_angle / vehicle.steering_ratio, -STEER_LIMIT), STEER_LIMIT)
    speeds = _carried(w, delta, yaw_rate, vehicle, lambda a: float(np.sin(a)), lambda a: float(np.cos(a)))
    # Python's max / min and numpy's differ only in the sign of a zero they pick, which the median's sum absorbs
    return float(_median(*speeds, max, min))


def wheels_at_cg(omega, steering_wheel_angle, yaw_rate, vehicle: EstimatorVehicle) -> tuple[np.ndarray, ...]:
    """Each wheel's speed carried to the CG's vx [m/s] (the module docstring): (fl, fr, rl, rr)."""
    w = np.asarray(omega, dtype=np.float64) * vehicle.tire_radius
    r = np.asarray(yaw_rate, dtype=np.float64)
    delta = np.clip(np.asarray(steering_wheel_angle, dtype=np.float64) / vehicle.steering_ratio, -STEER_LIMIT,
                    STEER_LIMIT)  # fmt: skip
    return _carried([w[..., k] for k in range(4)], delta, r, vehicle, np.sin, np.cos)


def _carried(w, delta, r, vehicle: EstimatorVehicle, sin, cos) -> tuple:
    """The four speeds R_eff omega (``w``: fl, fr, rl, rr) carried to the CG at road-wheel angle ``delta`` [rad] and
    yaw rate ``r`` [rad/s]: the module docstring's formulas, once for arrays and for one sample."""
    sine, cosine = sin(delta), cos(delta)
    lateral = (vehicle.lf + vehicle.lr) * r * sine
    half_front, half_rear = r * (vehicle.track_front / 2), r * (vehicle.track_rear / 2)
    fl = (w[0] - lateral) / cosine + half_front
    fr = (w[1] - lateral) / cosine - half_front
    rl = w[2] + half_rear
    rr = w[3] - half_rear
    return fl, fr, rl, rr


def _median(fl, fr, rl, rr, maximum, minimum):
    """The median of four, (sum - max - min) / 2, the order of operations of the C and ONNX exports."""
    total = ((fl + fr) + rl) + rr
    high = maximum(maximum(fl, fr), maximum(rl, rr))
    low = minimum(minimum(fl, fr), minimum(rl, rr))
    return ((total - high) - low) / 2


def mean_wheel_vx(omega, tire_radius: float) -> np.ndarray:
    """The naive vx [m/s] every table stands beside: R_eff [m] times the four wheel speeds' mean [rad/s] (last
    axis; the yaw terms of a left and a right wheel cancel, the steering's and the slips' do not)."""
    return tire_radius * np.mean(np.asarray(omega, dtype=np.float64), axis=-1)
