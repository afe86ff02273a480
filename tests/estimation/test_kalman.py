"""The single-track Kalman filter (vvenv.estimation.kalman) against closed forms, its C twin and a real car."""

import math

import numpy as np
import pytest
import scipy.linalg

from train.real_filters import score_folder
from train.real_logs import DEFAULT_REAL
from vvenv.errors import InvalidParameterError, LogError
from vvenv.estimation.filter_estimator import filter_log
from vvenv.estimation.kalman import CompiledKF, KalmanTuning, SingleTrackKF, expm3, with_stiffness
from vvenv.estimation.vehicle import EstimatorVehicle

# A mid-size sedan (the real sedan of ../shared/real/genesis_sedan: mass, inertia, CG from its repository's model)
SEDAN = dict(mass=2303.1, yaw_inertia=5520.1, lf=1.5213, lr=1.4987, track_front=1.6, track_rear=1.6,
             tire_radius=0.34, steering_ratio=15.87)  # fmt: skip
C_F, C_R = 152_838.0, 269_702.0  # its published axle stiffness [N/rad]


def test_expm3_equals_scipy():
    """The Taylor series with scaling and squaring against scipy's Pade expm, on matrices of the filter's size
    and larger (norms 1e-3 to 50): 1e-12 relative, about 100 roundings of 1e-16."""
    rng = np.random.default_rng(0)
    for scale in (1e-3, 0.1, 1.0, 50.0):
        m = rng.normal(size=(3, 3)) * scale
        ref = scipy.linalg.expm(m)
        assert np.allclose(np.reshape(expm3(list(m.ravel())), (3, 3)), ref, rtol=1e-12, atol=1e-12 * np.abs(ref).max())


def test_steady_state_sideslip_is_the_single_track_closed_form():
    """Constant speed and steering, the gyro reading the steady yaw rate: the filter settles on the closed form
    of the linear single-track model (Rajamani eq. 3.15-3.18): r = vx delta / (L + K vx^2), K = m (l_r / C_f -
    l_f / C_r) / L, and the rear axle's balance vy = l_r r - vx F_yr / C_r with F_yr = m l_f vx r / L. The zero-
    order-hold model has the continuous fixed point, so 1e-9 m/s (rounding) after 30 s."""
    vx, swa = 20.0, math.radians(30.0)
    car = EstimatorVehicle.load(SEDAN)
    car = with_stiffness(car, C_F, C_R)
    L, m = car.wheelbase, car.mass
    delta = swa / car.steering_ratio
    k_us = m * (car.lr / C_F - car.lf / C_R) / L
    r_ss = vx * delta / (L + k_us * vx * vx)
    vy_ss = car.lr * r_ss - vx * (m * car.lf * vx * r_ss / L) / C_R
    kf = SingleTrackKF(car)
    for _ in range(3000):
        vy, _std = kf.step(vx, swa, r_ss, vx * r_ss)
    assert vy == pytest.approx(vy_ss, abs=1e-9)
    assert kf.x[1] == pytest.approx(r_ss, abs=1e-12)
    assert abs(vy_ss) > 0.03 and abs(vy_ss - car.lr * r_ss) > 0.2  # neither vy = 0 nor l_r r is within 1e-9


def test_kinematic_blend_at_parking_speed():
    """At 1 m/s in a tight turn the tires do not slip: r = vx delta / L and vy = l_r r (Rajamani section 2.2,
    small angles as the linear model), within 2 mm/s (the pseudo-measurement's std at 1 m/s is 0.026 m/s, and
    the dynamic model agrees with it there)."""
    kf = SingleTrackKF(SEDAN)
    delta = math.radians(25.0)
    r = 1.0 * delta / (SEDAN["lf"] + SEDAN["lr"])
    for _ in range(500):
        vy, _ = kf.step(1.0, delta * SEDAN["steering_ratio"], r, r * 1.0)
    assert vy == pytest.approx(SEDAN["lr"] * r, abs=2e-3)
    assert abs(vy) > 0.2  # vy = 0 fails


def _real_log():
    import gzip

    path = sorted(DEFAULT_REAL.glob("*.csv.gz"))[0]
    with gzip.open(path, "rt") as f:
        header = f.readline().strip().split(",")
        data = np.loadtxt(f, delimiter=",")
    return {c: data[:, i] for i, c in enumerate(header)}


def test_numpy_and_c_agree_bit_for_bit_on_a_real_log():
    """The reference (Python floats) and the C (-ffp-contract=off) do the same IEEE operations: equal bits on
    20 s of the real race car, with the default tuning and with the a_y update and its gate."""
    import json

    vehicle = json.loads(next(DEFAULT_REAL.glob("ferrari_250lm.json")).read_text())
    vehicle.pop("cg_height", None)
    c = {k: v[:2000] for k, v in _real_log().items()}
    for tuning in (KalmanTuning(), KalmanTuning(ay_std=1.0)):
        compiled = filter_log(vehicle, c, tuning)
        kf = SingleTrackKF(vehicle, tuning)
        kf.reset(float(c["yaw_rate"][0]))
        ref = np.array(
            [kf.step(*u) for u in zip(compiled["vx"], c["steering_wheel_angle"], c["yaw_rate"], c["ay"], strict=True)]
        )
        np.testing.assert_array_equal(ref[:, 0], compiled["vy"])
        np.testing.assert_array_equal(ref[:, 1], compiled["vy_std"])


def test_beats_the_reference_filter_on_the_real_race_car_from_a_cold_start():
    """The 11 pieces of the Ferrari 250 LM (tests/fixtures/real), each from a cold start, no stiffness given:
    pooled vy RMSE at most the 0.345 m/s of the linear KF *given* the published stiffness
    (tests/fixtures/real/README.md). vy = 0 scores 0.744 and l_r r 0.998 there, so both fail this bound."""
    result = score_folder(DEFAULT_REAL, network=False)
    assert result["VY0"]["vy_rmse"] > 0.345 and result["LR_R"]["vy_rmse"] > 0.345  # the bound rejects both
    assert result["KF"]["vy_rmse"] <= 0.345
    assert result["KF"]["vy_rmse"] < 0.5 * result["VY0"]["vy_rmse"]


def test_the_textbook_row_reproduces_the_published_reference_filter():
    """TEXTBOOK_GIVEN (``kalman.TEXTBOOK``, given the published C_f, C_r) against the README's figures of that
    filter on the 11 race-car pieces: pooled vy RMSE 0.345 m/s, mean NRMS 19.3 %, sideslip RMS 0.85 deg, each
    within the 5 % the reproduction asks (measured: -2.1 to -2.4 %). The same tuning reproduces the sedan's three
    figures within 4 % (docs/design.md; the sedan's logs are not in tests/fixtures)."""
    row = score_folder(DEFAULT_REAL, network=False)["TEXTBOOK_GIVEN"]
    assert row["vy_rmse"] == pytest.approx(0.345, rel=0.05)
    assert row["vy_nrms"] == pytest.approx(19.3, rel=0.05)
    assert row["beta_rms_deg"] == pytest.approx(0.85, rel=0.05)


def test_a_biased_accelerometer_does_not_move_vy():
    """A 0.5 m/s^2 offset on a_y: the default filter does not read a_y (vy bit for bit the same); with the a_y
    update on, the offset state takes it up, and vy moves by less than 0.05 m/s after its first 10 s (the
    offset's start std is 0.5 m/s^2; an integrator of a_y - r vx would drift by 0.5 m/s every second)."""
    import json

    vehicle = json.loads(next(DEFAULT_REAL.glob("ferrari_250lm.json")).read_text())
    vehicle.pop("cg_height", None)
    c = _real_log()
    biased = dict(c, ay=c["ay"] + 0.5)
    clean, moved = filter_log(vehicle, c), filter_log(vehicle, biased)
    np.testing.assert_array_equal(clean["vy"], moved["vy"])
    tuning = KalmanTuning(ay_std=1.0)
    clean, moved = filter_log(vehicle, c, tuning), filter_log(vehicle, biased, tuning)
    assert np.abs(moved["vy"] - clean["vy"])[1000:].max() < 0.05


def test_estimator_vehicle_takes_a_stiffness_only_when_given():
    """A catalog car loads without its simulator's stiffness (the estimator must not read the truth); a front
    stiffness alone, a std larger than its value, a string mass: typed errors; a rear one alone takes the front
    at the prior's per-load ratio (C_f / C_r = l_r / l_f)."""
    assert not EstimatorVehicle.load("e_class_sedan").stiffness_given
    assert CompiledKF("e_class_sedan").given is False
    with pytest.raises(LogError, match="without rear_axle_stiffness"):
        EstimatorVehicle.load({**SEDAN, "front_axle_stiffness": 1e5})
    with pytest.raises(InvalidParameterError, match="both"):
        EstimatorVehicle(**SEDAN, front_axle_stiffness=1e5)
    for car in (EstimatorVehicle.load(SEDAN), with_stiffness(SEDAN, C_F, C_R)):  # to_dict reads back as itself
        assert EstimatorVehicle.load(car.to_dict()) == car
    rear_only = EstimatorVehicle.load({**SEDAN, "rear_axle_stiffness": 2e5})  # the front at the prior's ratio
    assert rear_only.front_axle_stiffness == pytest.approx(2e5 * SEDAN["lr"] / SEDAN["lf"], rel=1e-12)
    with pytest.raises(LogError, match="larger"):
        EstimatorVehicle.load({**SEDAN, "front_axle_stiffness": 1e5, "rear_axle_stiffness": 1e5,
                               "rear_axle_stiffness_std": 1e30})  # fmt: skip
    with pytest.raises(InvalidParameterError):
        EstimatorVehicle(**{**SEDAN, "mass": "1500"})
    with pytest.raises(InvalidParameterError, match="non-finite"):
        CompiledKF(SEDAN).run([np.nan], [0.0], [0.0], [0.0])


def test_gate_log_equals_the_gate_sample_by_sample():
    """The whole-log gate against ``PlausibilityGate`` called per sample on a real log with a 1e30 wheel speed,
    a 3 rad steering glitch and a CAN invalid marker on the yaw rate: equal bits, equal counts (3 masked); the
    same in blocks split at, next to and after the faults."""
    from vvenv.estimation.features import INPUT_SIGNALS
    from vvenv.estimation.gate import PlausibilityGate, gate_log

    c = _real_log()
    u = np.stack([c[s] for s in INPUT_SIGNALS], axis=1)[:3000].copy()
    u[500, 4], u[1200, 3], u[2000, 2] = 1e30, u[1199, 3] + 3.0, 4294967295.0
    gated, masked = gate_log(u, 0.30875, 100.0)
    gate = PlausibilityGate(0.30875, 100.0)
    reference = np.array([gate(row) for row in u])
    np.testing.assert_array_equal(gated, reference)
    np.testing.assert_array_equal(masked, gate.masked)
    assert masked.sum() == 3
    blocks = PlausibilityGate(0.30875, 100.0)  # in blocks (as filter_log runs it): a fault across a boundary
    np.testing.assert_array_equal(
        np.concatenate([blocks.run(b) for b in np.split(u, [499, 500, 1300, 2001])]), reference
    )
    np.testing.assert_array_equal(blocks.masked, gate.masked)


def test_vvenv_estimate_model_kf_writes_the_filter(tmp_path):
    """``vvenv estimate --model kf`` on a real lap (CSV): the filter's values to the CSV's 5 decimals, and vy
    closer to the GNSS-INS truth than vy = 0 and than l_r r."""
    import csv
    import json

    from vvenv.logs import estimate_log

    c = _real_log()
    log = tmp_path / "lap.csv"
    columns = ["time", *[k for k in c if k not in ("t", "vx", "vy")]]
    np.savetxt(log, np.stack([c["t"], *[c[k] for k in columns[1:]]], axis=1), delimiter=",", fmt="%.9g",
               header=",".join(columns), comments="")  # fmt: skip
    vehicle = json.loads(next(DEFAULT_REAL.glob("ferrari_250lm.json")).read_text())
    vehicle.pop("cg_height", None)
    out = tmp_path / "kf.csv"
    info: dict = {}
    rows = estimate_log(log, vehicle, out, model="kf", info=info)
    with open(out) as f:
        table = list(csv.DictReader(f))
    assert rows == len(c["t"]) == len(table) and list(table[0]) == ["time", "vx_hat", "vy_hat", "vy_std", "fault"]
    vy = np.array([float(r["vy_hat"]) for r in table])
    written = np.loadtxt(log, delimiter=",", skiprows=1)  # the filter's own run on the log as written
    ref = filter_log(vehicle, {k: written[:, i] for i, k in enumerate(columns)})
    assert np.abs(vy - ref["vy"]).max() <= 5.1e-6  # the CSV's 5 decimals
    rmse = lambda e: np.sqrt(np.mean(e**2))  # noqa: E731
    assert rmse(vy - c["vy"]) < min(rmse(c["vy"]), rmse(vehicle["lr"] * c["yaw_rate"] - c["vy"]))
