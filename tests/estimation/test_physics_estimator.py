"""The physics hybrid (``FeatureSpec.physics``): online equals offline with the stiffness identified while it
drives; the stiffness input changes vy as the single-track physics says; the shipped model on the real race car
beside vy = 0 and the textbook filter; the env hosts it with the stiffness in the observation."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import vvenv  # noqa: F401  (registers the env ids)
from recorders import read_episode, record_test
from train.features import (
    FeatureSpec,
    Scaler,
    episode_signals,
    online_identification,
    physics_vy,
    vx_features,
    vy_features,
)
from train.models import make_fnn, numpy_fnn
from train.real_logs import evaluate_real
from train.transfer import fit_physics_sigma, physics_errors
from vvenv.estimation import EstimatorArtifact, OnlineEstimator, load_estimator
from vvenv.estimation.identify import PhysicsSigma
from vvenv.estimation.online import carries_sigma
from vvenv.estimation.vehicle_file import REAR_KEY
from vvenv.scenarios.campaigns import TestSpec
from vvenv.scenarios.episode import run_test
from vvenv.simulator.analysis import effective_axle_stiffness
from vvenv.simulator.vehicles import get_vehicle, with_overrides

INPUTS = ["ax", "ay", "yaw_rate", "steering_wheel_angle", "omega_fl", "omega_fr", "omega_rl", "omega_rr"]


@pytest.fixture(scope="module")
def sine(tmp_path_factory):
    out = tmp_path_factory.mktemp("rec")
    spec = TestSpec("phys/sine", "sine", "vvenv/SineSteer-v0", "c_class_sedan", "dry", 0.0, 70.0, seed=5)
    return read_episode(record_test(spec, out)["file"])


def test_online_physics_estimates_equal_offline_with_the_stiffness_identified_online(sine):
    """A physics artifact (random networks, real scaling: the plumbing) gives online, sample by sample, the
    offline pipeline's estimates with the offline identification's C_r(k) (1e-9 m/s), and ends with the same
    identified stiffness (1e-6 relative); the car's parameters carry no stiffness, so it is identified."""
    import torch

    torch.manual_seed(0)
    spec = FeatureSpec(kinematic=True, residual=True, physics=True)
    s = episode_signals(sine, spec)
    fx = vx_features(s, spec)
    fy = vy_features(s, s.vx, spec)
    art = EstimatorArtifact(
        numpy_fnn(make_fnn(fx.shape[1], 3, 8, 0.01), 0.01),
        numpy_fnn(make_fnn(fy.shape[1], 3, 8, 0.01), 0.01),
        Scaler.fit(fx).maxima,
        Scaler.fit(fy).maxima,
        dict(spec.__dict__),
        {},
    )
    vx_off = art.estimate_vx(fx)
    ((c_rear, roll, _rel),) = online_identification([s], [vx_off], ["car"], ["a"])
    vy_off = art.estimate_vy(vy_features(s, vx_off, spec, physics_vy(s, vx_off, (c_rear, roll))))
    assert REAR_KEY not in sine.vehicle
    online = OnlineEstimator(art, sine.vehicle)
    est = np.array([online.step(*row[:4], row[4:]) for row in sine.select(INPUTS)])
    assert np.abs(est[:, 0] - vx_off).max() < 1e-9 and np.abs(est[:, 1] - vy_off).max() < 1e-9
    assert online.stiffness.source == "identified" and online.stiffness.rear == pytest.approx(c_rear[-1], rel=1e-6)
    online.reset()  # a new episode forgets the identification: the same bits again
    assert np.array_equal(np.array([online.step(*row[:4], row[4:]) for row in sine.select(INPUTS)[:80]]), est[:80])
    given = OnlineEstimator(art, {**sine.vehicle, REAR_KEY: 9.9e4})
    assert given.stiffness.source == "given" and given.stiffness.rear == 9.9e4


STEP_SPEED_KPH = 80.0


def _steady_vy(vehicle, c_rear, model="physics"):
    """A 4 m/s^2 step steer at 80 km/h on dry: the truth's and the physics model's mean vy over the last 2 s
    of the hold [m/s], the model given ``c_rear``; and both RMSEs (model, vy = 0) over the run."""
    rows, truth = [], []
    spec = TestSpec("phys/step", "step", "vvenv/StepSteer-v0", vehicle, "dry", 0.0, STEP_SPEED_KPH, seed=2)

    def on_step(obs, action, reward, terminated, truncated, info):
        rows.append(
            (*obs["acceleration"][:2], obs["angular_rate"][2], obs["steering_wheel_angle"][0], *obs["wheel_speed"])
        )
        truth.append((info["time"], info["vy"]))

    run_test(spec, on_step=on_step)
    params = {**vehicle.to_dict(), REAR_KEY: c_rear}
    est = OnlineEstimator(model, params)
    vy_hat = np.array([est.step(*r[:4], r[4:]) for r in np.array(rows, dtype=float)])[:, 1]
    t, vy = np.array(truth).T
    hold = (t > 3.2) & (t < 5.1)
    rmse = float(np.sqrt(np.mean((vy_hat - vy) ** 2)))
    return float(vy[hold].mean()), float(vy_hat[hold].mean()), rmse, float(np.sqrt(np.mean(vy**2)))


def test_the_stiffness_input_changes_vy_as_the_physics_says():
    """Two cars that differ only in rear-axle stiffness (rear compliance steer 0 against 0.03 rad per F_y/F_z:
    effective C_r x1.5), the same steady step steer: the truth's steady vy differs by Delta (the rear slip
    vx F_yr / C_r; measured ~0.2 m/s); the shipped physics model, each car's effective C_r given, reproduces
    Delta within 25 % (tire saturation and roll make the simulator's Delta differ from the linear formula's)
    and each steady vy within 0.05 m/s. Given the other car's stiffness it gets Delta's sign wrong (the test
    fails for an estimator that ignores the input), and its RMSE is below 0.5 x vy = 0's (fails for vy = 0)."""
    base = with_overrides(get_vehicle("c_class_sedan"), compliance_steer_rear=0.0)
    stiff = with_overrides(base, name="c_class_sedan_stiff_rear", compliance_steer_rear=0.03)
    c_base, c_stiff = effective_axle_stiffness(base)[1], effective_axle_stiffness(stiff)[1]
    assert c_stiff > 1.3 * c_base
    true_a, hat_a, rmse_a, zero_a = _steady_vy(base, c_base)
    true_b, hat_b, rmse_b, zero_b = _steady_vy(stiff, c_stiff)
    delta_true, delta_hat = true_b - true_a, hat_b - hat_a
    assert abs(delta_true) > 0.1
    assert delta_hat == pytest.approx(delta_true, rel=0.25)
    assert hat_a == pytest.approx(true_a, abs=0.05) and hat_b == pytest.approx(true_b, abs=0.05)
    _, swapped_a, _, _ = _steady_vy(base, c_stiff)
    _, swapped_b, _, _ = _steady_vy(stiff, c_base)
    assert np.sign(swapped_b - swapped_a) != np.sign(delta_true)
    assert rmse_a < 0.5 * zero_a and rmse_b < 0.5 * zero_b


def test_shipped_physics_model_on_the_real_race_car():
    """The Ferrari 250 LM log (tests/fixtures/real, 11 x 50 s, GNSS-INS truth). Given the rear stiffness that the
    online identification finds on the car's other pieces (``vvenv identify``'s protocol, never the piece
    itself): pooled vy RMSE <= 0.24 m/s (issue 17's target: 0.7 x the 0.345 m/s of the published linear Kalman
    filter). Identifying while it drives, from a cold start at the first piece: below 0.4 x vy = 0's and below
    the textbook filter with the published stiffness (0.338 m/s here). A constant or zero vy fails both (vy = 0
    scores 0.74 m/s)."""
    result = evaluate_real("physics")
    naive, reference = result["naive"], result["textbook_given"]
    assert result["fnn_id"]["vy_rmse"] <= 0.24
    for est in ("fnn", "fnn_id"):
        assert result[est]["vy_rmse"] < 0.4 * naive["vy_rmse"] and result[est]["vy_rmse"] < reference["vy_rmse"]
    assert naive["vy_rmse"] > 0.6


def test_env_hosts_the_physics_model_with_the_stiffness_in_the_observation():
    """gym.make(id, estimator="physics") passes the env checker (the observation space with axle_stiffness and
    its std); the observed stiffness is the estimator's (float32 of it) and moves off its start value while the
    car steers at 60 km/h (identification runs online); it runs compiled (the C step reports the stiffness
    through vvenv_extra); two envs with one seed give the same bits."""
    envs = [gym.make("vvenv/SineSteer-v0", vehicle="pickup_truck", estimator="physics") for _ in range(2)]
    try:
        check_env(envs[0])
        runs = []
        for env in envs:
            obs, info = env.reset(seed=0)
            start = obs["axle_stiffness"].copy()
            driver = env.unwrapped.make_driver(lambda o, i: (i["vx"], i["vy"]))
            driver.reset(obs, info)
            seen = []
            for _ in range(700):
                obs, _r, _t, _tr, info = env.step(driver(obs, info, env.unwrapped.sample_dt))
                seen.append(np.concatenate([obs["vy_hat"], obs["axle_stiffness"], obs["axle_stiffness_std"]]))
            runs.append(np.array(seen))
            estimator = env.get_wrapper_attr("estimator")
            assert env.get_wrapper_attr("backend_used") == "compiled"
            assert obs["axle_stiffness"][1] == np.float32(estimator.stiffness.rear)
            assert abs(obs["axle_stiffness"][1] - start[1]) > 0.01 * start[1] and obs["axle_stiffness_std"][1] > 0
        assert np.array_equal(runs[0], runs[1])
    finally:
        for env in envs:
            env.close()


def test_physics_sigma_fit_recovers_a_known_variance_model():
    """Errors drawn from N(0, a^2 + (c s)^2 + (s rel)^2) with a = 0.02 m/s, c = 0.3 and the shares s and relative
    stds rel of a drive: the likelihood fit finds a and c within 3 % (200k samples: a 6-sigma bound of the
    estimator's scatter), and the vx floor is the RMS vx error."""
    rng = np.random.default_rng(7)
    n = 200_000
    slip, rel = np.abs(rng.normal(0.0, 0.4, n)), rng.uniform(0.0, 0.3, n)
    std = np.sqrt(0.02**2 + (0.3 * slip) ** 2 + (slip * rel) ** 2)
    errors = {"vy": [rng.normal(0.0, std)], "slip": [slip], "rel": [rel], "vx": [np.full(n, 0.05)]}
    fit = fit_physics_sigma(errors)
    assert fit.a == pytest.approx(0.02, rel=0.03) and fit.c == pytest.approx(0.3, rel=0.03)
    assert fit.vx_a == pytest.approx(0.05)


def test_online_physics_sigma_equals_offline(sine):
    """A physics artifact with a PhysicsSigma calibration: the online estimator's (vx_std, vy_std) at every step
    are the offline ones (``train.transfer.physics_errors``' tire share and relative std through
    ``PhysicsSigma``) within 1e-9 m/s; ``vvenv estimate`` and the env then carry vx_std, vy_std."""
    shipped = load_estimator("physics")
    calibration = {"vx_a": 0.04, "a": 0.02, "c": 0.3}
    art = EstimatorArtifact(
        shipped.vx,
        shipped.vy,
        shipped.vx_maxima,
        shipped.vy_maxima,
        shipped.spec,
        {**shipped.info, "sigma": calibration},
    )
    assert carries_sigma(art)
    errors = physics_errors(art, [sine])
    offline = PhysicsSigma(**calibration).vy_std(errors["slip"][0], errors["rel"][0])
    online = OnlineEstimator(art, sine.vehicle)
    stds = []
    for row in sine.select(INPUTS):
        online.step(*row[:4], row[4:])
        stds.append(online.sigma)
    stds = np.array(stds)
    assert np.abs(stds[:, 1] - offline).max() < 1e-9 and np.all(stds[:, 0] == 0.04)


@pytest.mark.parametrize(
    "fault, end, reason",
    [
        (lambda u: u.__setitem__((slice(1500, 1700), slice(4, 8)), 0.0), 1700, "wheel dropout"),  # 2 s, all wheels
        (lambda u: u.__setitem__((slice(1500, 2500), 2), u[1500, 2]), 2500, "yaw rate stuck"),  # 10 s
    ],
    ids=["wheels_dropped_2s", "yaw_rate_stuck_10s"],
)
def test_a_sensor_fault_does_not_corrupt_the_identified_stiffness(fault, end, reason):
    """The physics model on the first real race-car lap (identified from a cold start) with all wheel speeds at 0
    for 2 s, or the yaw rate stuck for 10 s, from t = 15 s: the guard holds the identification (status names
    the reason) and keeps its last trusted value (C_r at the fault's end within 2 % of its value before: the
    hold plus the 1 s roll-back); at the lap's end C_r is within 10 % of the clean run's (before: 284,557 and
    1.6e6 N/rad against 106,900; now +4 / +6 %), and from 5 s after the fault to the lap's end vy differs from the
    clean run by less than 0.05 m/s RMS (measured 0.033 / 0.032; before: up to 1.15 and 1.36 m/s for the rest of
    the lap). The clean lap holds nothing."""
    import gzip
    import json

    from train.real_logs import DEFAULT_REAL
    from vvenv.estimation import OnlineEstimator, load_estimator
    from vvenv.estimation.features import INPUT_SIGNALS

    with gzip.open(DEFAULT_REAL / "ferrari_250lm__lap_00.csv.gz", "rt") as f:
        header = f.readline().strip().split(",")
        data = np.loadtxt(f, delimiter=",")
    c = {k: data[:, i] for i, k in enumerate(header)}
    vehicle = json.loads((DEFAULT_REAL / "ferrari_250lm.json").read_text())
    artifact = load_estimator("physics")

    def run(u):
        est = OnlineEstimator(artifact, vehicle)
        out = [(*est.step(row[0], row[1], row[2], row[3], row[4:8]), est.stiffness.rear) for row in u]
        return np.array(out), est.status["identification"]

    u = np.stack([c[s] for s in INPUT_SIGNALS], axis=1)
    clean, clean_status = run(u)
    assert clean_status["faults"] == {}
    faulty_u = u.copy()
    fault(faulty_u)
    faulty, status = run(faulty_u)
    assert status["faults"].get(reason, 0) > 0
    assert faulty[end - 1, 2] == pytest.approx(clean[1499, 2], rel=0.02)
    assert faulty[-1, 2] == pytest.approx(clean[-1, 2], rel=0.10)
    after = slice(end + 500, None)
    assert np.sqrt(np.mean((faulty[after, 1] - clean[after, 1]) ** 2)) < 0.05


def test_the_c_step_holds_the_identification_as_numpy_does(tmp_path):
    """The generated C step (double) of the shipped physics model with its guard, on the real race-car lap with
    the wheel drop-out and then a stuck yaw rate: equal to the numpy estimator within 1e-9 m/s (the same
    operations; the healthy case is tests/test_export.py's)."""
    import gzip
    import json

    from train.real_logs import DEFAULT_REAL
    from vvenv.estimation import OnlineEstimator, load_estimator
    from vvenv.estimation.export import CompiledEstimator
    from vvenv.estimation.features import INPUT_SIGNALS

    with gzip.open(DEFAULT_REAL / "ferrari_250lm__lap_00.csv.gz", "rt") as f:
        header = f.readline().strip().split(",")
        data = np.loadtxt(f, delimiter=",")
    c = {k: data[:, i] for i, k in enumerate(header)}
    vehicle = json.loads((DEFAULT_REAL / "ferrari_250lm.json").read_text())
    u = np.stack([c[s] for s in INPUT_SIGNALS], axis=1)
    u[1500:1700, 4:8] = 0.0
    u[3000:3600, 2] = u[3000, 2]
    artifact = load_estimator("physics")
    numpy_est = OnlineEstimator(artifact, vehicle)
    ref = np.array([numpy_est.step(row[0], row[1], row[2], row[3], row[4:8]) for row in u])
    assert set(numpy_est.status["identification"]["faults"]) >= {"wheel dropout", "yaw rate stuck"}
    compiled = CompiledEstimator(artifact, vehicle, cache_dir=tmp_path)
    np.testing.assert_allclose(compiled.run(u), ref, rtol=0, atol=1e-9)
