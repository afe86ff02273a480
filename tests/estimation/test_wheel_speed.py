"""vx from the wheels (vvenv.estimation.wheel_speed) against rigid-body kinematics and a recorded pybullet run."""

from __future__ import annotations

import numpy as np
import pytest

from recorders import read_episode
from vvenv.estimation.features import INPUT_SIGNALS
from vvenv.estimation.vehicle import EstimatorVehicle
from vvenv.estimation.wheel_speed import STEER_LIMIT, mean_wheel_vx, wheel_vx, wheel_vx_sample, wheels_at_cg

CAR = EstimatorVehicle(mass=1500.0, yaw_inertia=2500.0, lf=1.2, lr=1.5, track_front=1.55, track_rear=1.5,
                       tire_radius=0.31, steering_ratio=15.0)  # fmt: skip


def _free_rolling(vx, vy, r, delta, car=CAR):
    """Wheel speeds [rad/s] of wheels rolling without slip on the body's rigid motion (Rajamani section 2.2): each
    wheel centre moves at (vx - r y_i, vy + r x_i), the wheel turns at its component along its own heading."""

    def along(x_i, y_i, heading):
        return ((vx - r * y_i) * np.cos(heading) + (vy + r * x_i) * np.sin(heading)) / car.tire_radius

    tf, tr = car.track_front / 2, car.track_rear / 2
    return np.stack([along(car.lf, tf, delta), along(car.lf, -tf, delta), along(-car.lr, tr, 0.0 * delta),
                     along(-car.lr, -tr, 0.0 * delta)], axis=-1)  # fmt: skip


def test_free_rolling_wheels_give_the_cgs_vx_exactly():
    """With vy = l_r r (the kinematic single-track), four free-rolling wheels at any speed, yaw rate and steer
    give vx to rounding (1e-9 m/s); the four wheels' mean is off by the steering's cosine and sine terms."""
    rng = np.random.default_rng(0)
    vx, r, delta = rng.uniform(1, 40, 1000), rng.uniform(-0.6, 0.6, 1000), rng.uniform(-0.6, 0.6, 1000)
    omega = _free_rolling(vx, CAR.lr * r, r, delta)
    np.testing.assert_allclose(wheel_vx(omega, delta * CAR.steering_ratio, r, CAR), vx, rtol=0, atol=1e-9)
    assert np.abs(mean_wheel_vx(omega, CAR.tire_radius) - vx).max() > 0.1  # the naive mean is not exact


def test_a_sideslip_beyond_the_kinematic_moves_vx_by_half_its_steer_term():
    """vy = l_r r + dv moves both front wheels' vx by +dv tan(delta) and leaves the rear exact, so the median (the
    mean of a front and a rear) is off by exactly dv tan(delta) / 2: the closed form, to 1e-9 m/s."""
    vx, r, delta, dv = 20.0, 0.2, 0.1, 0.8
    omega = _free_rolling(vx, CAR.lr * r + dv, r, delta)
    got = wheel_vx(omega, delta * CAR.steering_ratio, r, CAR)
    assert got == pytest.approx(vx + dv * np.tan(delta) / 2, abs=1e-9)


def test_a_spinning_and_a_locked_wheel_are_ignored():
    """A driven wheel spinning 20 % fast and a braked one locked at 70 % of its speed: the median of the four is
    the two free-rolling wheels' vx (exact), where the mean is 0.5 m/s off at 20 m/s."""
    vx, r, delta = 20.0, 0.1, 0.05
    omega = _free_rolling(vx, CAR.lr * r, r, delta)
    omega[0] *= 1.2
    omega[3] *= 0.7
    assert wheel_vx(omega, delta * CAR.steering_ratio, r, CAR) == pytest.approx(vx, abs=1e-9)
    assert abs(mean_wheel_vx(omega, CAR.tire_radius) - vx) > 0.4


def test_on_a_recorded_lane_change_it_beats_the_wheels_mean(lane_change_recording):
    """The recorded ISO double lane change of the pickup (pybullet, slip tires, noisy wheel sensors with per-wheel
    radius offsets): vx RMSE against the truth at most 0.7x the four wheels' mean's, the naive vx of every table
    (measured 0.037 against 0.063 m/s). The run holds its speed, so an absolute bound would let a constant pass:
    the bound is relative here, absolute in the kinematic tests above."""
    e = read_episode(lane_change_recording)
    u = e.select(list(INPUT_SIGNALS))
    car = EstimatorVehicle.load(e.vehicle)
    truth = e.select(["vx"])[:, 0]
    median = wheel_vx(u[:, 4:8], u[:, 3], u[:, 2], car)
    mean = mean_wheel_vx(u[:, 4:8], car.tire_radius)
    rmse = lambda x: float(np.sqrt(np.mean((x - truth) ** 2)))  # noqa: E731
    print(f"vx RMSE: median {rmse(median):.4f}, mean {rmse(mean):.4f} m/s")
    assert rmse(median) < 0.7 * rmse(mean)


def test_the_yaw_terms_have_pybullets_signs(lane_change_recording):
    """Against the simulator's own wheels (pybullet, the recorded lane change, |r t / 2| up to 0.26 m/s): each raw
    wheel's error R_eff omega - vx regressed on r t / 2 has slope -1 for the left wheels and +1 for the right ones
    (rigid-body kinematics, y left; measured -1.22, +1.23, -1.14, +1.08: the rest is the loaded tires' smaller
    radius), and carried to the CG the slopes drop below 0.3 (measured 0.08-0.23). A sign error in the
    conversion would double them instead."""
    e = read_episode(lane_change_recording)
    u = e.select(list(INPUT_SIGNALS))
    car = EstimatorVehicle.load(e.vehicle)
    truth, r = e.select(["vx"])[:, 0], u[:, 2]
    at_cg = wheels_at_cg(u[:, 4:8], u[:, 3], r, car)
    tracks = (car.track_front, car.track_front, car.track_rear, car.track_rear)
    for i, (side, track) in enumerate(zip((-1.0, 1.0, -1.0, 1.0), tracks, strict=True)):
        x = np.column_stack([r * track / 2, np.ones_like(r)])
        raw = np.linalg.lstsq(x, u[:, 4 + i] * car.tire_radius - truth, rcond=None)[0][0]
        carried = np.linalg.lstsq(x, at_cg[i] - truth, rcond=None)[0][0]
        assert raw == pytest.approx(side, abs=0.4)
        assert abs(carried) < 0.3


def test_one_sample_in_floats_is_the_arrays_bits():
    """``wheel_vx_sample`` (the envs' step) against ``wheel_vx`` (vvenv estimate's blocks) on 20,000 random samples,
    steering beyond the lock (clipped) and one spinning and one locked wheel included: the same bits, the round trip
    that keeps the online step equal to the block."""
    rng = np.random.default_rng(7)
    n = 20000
    omega = 60.0 + 5.0 * rng.normal(size=(n, 4))
    omega[::50, 0] *= 1.5  # a spinning wheel
    omega[::70, 3] = 0.0  # a locked one
    steer = CAR.steering_ratio * STEER_LIMIT * 1.5 * rng.uniform(-1, 1, n)  # a third of them past the lock
    r = rng.normal(scale=0.8, size=n)
    block = wheel_vx(omega, steer, r, CAR)
    one = np.array(
        [wheel_vx_sample(w.tolist(), float(d), float(y), CAR) for w, d, y in zip(omega, steer, r, strict=True)]
    )
    assert np.array_equal(one, block)
