"""Uncertainty of the estimates (``vvenv.estimation.ensemble``, ``train.ensemble``): the calibration fit against
the likelihood it maximises, the coverage measure against the normal distribution, the shipped ensemble online
against offline, its sigma in the observation and in ``vvenv estimate``'s CSV, its calibration on a car none of
its members saw, the widening under a reported fault, and the file's bad-input paths."""

from __future__ import annotations

import json
import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from recorders import build_dataset, read_episode, record_test
from train.ensemble import calibrate, choose_cars, ensemble_estimates, train_ensemble
from train.fault_costs import FAULT_CASES, default_fault_tests, fault_control_table, record, replay
from train.features import DatasetError
from vvenv import cli
from vvenv.estimation import (
    ArtifactError,
    EnsembleArtifact,
    EstimatorArtifact,
    NumpyFNN,
    OnlineEstimator,
    load_estimator,
)
from vvenv.estimation.ensemble import Calibration
from vvenv.estimation.features import INPUT_SIGNALS
from vvenv.estimation.metrics import coverage
from vvenv.estimation.online import FAULT_SIGMA_FACTOR
from vvenv.scenarios.campaigns import TestSpec, random_vehicles
from vvenv.scenarios.drivers import VY_PRIOR_STD, SpeedController, trusted_vy
from vvenv.simulator.sensors import Fault
from vvenv.simulator.vehicles import get_vehicle


@pytest.fixture(scope="module")
def ensemble():
    return load_estimator("ensemble")


@pytest.fixture(scope="module")
def unseen_dlcs(tmp_path_factory):
    """Recorded ISO double lane changes of the paper's three unseen cars (in no member's training set nor among
    the calibration cars), 60 km/h, dry, default noisy sensors."""
    out = tmp_path_factory.mktemp("unseen")
    episodes = []
    for car in ("compact_suv", "midsize_sedan", "pickup_truck"):
        spec = TestSpec(f"u/{car}", "u", "vvenv/DoubleLaneChange-v0", car, "dry", 0.0, 60.0, 3)
        episodes.append(read_episode(out / record_test(spec, out)["file"]))
    return episodes


@pytest.fixture(scope="module")
def unseen_dlc(unseen_dlcs):
    return unseen_dlcs[0]


def test_calibration_fit_recovers_the_variance_model_it_maximises():
    # Errors drawn from N(0, a^2 + (c s)^2): the maximum-likelihood fit is consistent; with 200,000 samples
    # its relative standard error is ~0.5 % (Fisher information), so 3 % is a 6-sigma bound.
    rng = np.random.default_rng(0)
    spread = rng.gamma(2.0, 0.02, 200_000)
    a, c = 0.03, 2.5
    error = rng.normal(0.0, np.sqrt(a * a + (c * spread) ** 2))
    fit = calibrate(error, spread)
    assert fit.a == pytest.approx(a, rel=0.03)
    assert fit.c == pytest.approx(c, rel=0.03)


def test_coverage_of_gaussian_errors_is_the_normal_distributions():
    # P(|z| < 1) = erf(1 / sqrt 2) = 0.6827, P(|z| < 2) = 0.9545; 1e6 samples: standard error 5e-4.
    rng = np.random.default_rng(1)
    sigma = rng.uniform(0.01, 1.0, 1_000_000)
    error = rng.normal(0.0, sigma)
    assert coverage(error, sigma, 1.0) == pytest.approx(math.erf(1 / math.sqrt(2)), abs=0.003)
    assert coverage(error, sigma, 2.0) == pytest.approx(math.erf(2 / math.sqrt(2)), abs=0.003)


def test_online_ensemble_equals_offline(ensemble, unseen_dlc):
    """The causal step gives the offline estimates and sigmas sample for sample (1e-9 m/s, as one estimator)."""
    offline = ensemble_estimates(ensemble, unseen_dlc)
    est = OnlineEstimator(ensemble, unseen_dlc.vehicle)
    rows = []
    for u in unseen_dlc.select(list(INPUT_SIGNALS)):
        rows.append((*est.step(*u[:4], u[4:]), *est.sigma))
    online = np.array(rows)
    for i, key in enumerate(("vx_hat", "vy_hat", "vx_std", "vy_std")):
        assert np.max(np.abs(online[:, i] - offline[key])) < 1e-9, key


def test_sigma_is_calibrated_on_unseen_cars_and_a_wrong_sigma_is_not(ensemble, unseen_dlcs):
    """Pooled over the three unseen cars' lane changes: the 2-sigma band holds the truth for at least 80 % of the
    samples and the 1-sigma band for at most 90 % (the targets are 95 ± 5 % and 68 ± 10 %; the bounds are looser
    because three episodes are few and each car's rolling-radius error is one offset over its whole episode:
    the campaign-wide figures are measured by ``vvenv ensemble``). The bounds discriminate: a sigma 3x too
    narrow fails the first, 3x too wide the second, and a constant sigma of the same mean covers fewer of the
    vy samples of the lane change itself than the ensemble's."""
    parts = [ensemble_estimates(ensemble, e) for e in unseen_dlcs]
    for sig in ("vx", "vy"):
        error = np.concatenate([p[f"{sig}_hat"] - p[sig] for p in parts])
        std = np.concatenate([p[f"{sig}_std"] for p in parts])
        assert coverage(error, std, 2.0) >= 0.80, sig
        assert coverage(error, std, 1.0) <= 0.90, sig
        assert coverage(error, std / 3, 2.0) < 0.80, sig
        assert coverage(error, 3 * std, 1.0) > 0.90, sig
    error = np.concatenate([p["vy_hat"] - p["vy"] for p in parts])
    std = np.concatenate([p["vy_std"] for p in parts])
    moving = np.abs(np.concatenate([p["vy"] for p in parts])) > 0.05
    flat = np.full_like(std, std.mean())
    assert coverage(error[moving], flat[moving], 1.0) < coverage(error[moving], std[moving], 1.0)


@pytest.mark.filterwarnings("ignore:.*different from the unwrapped version")
def test_observation_carries_sigma_and_passes_the_env_checker(ensemble):
    env = gym.make("vvenv/StepSteer-v0", vehicle="pickup_truck", estimator="ensemble")
    try:
        check_env(env)  # the wrapped env: the observation space with vx_std, vy_std is what is checked
        obs, _ = env.reset(seed=0)
        assert {"vx_hat", "vy_hat", "vx_std", "vy_std"} <= set(obs)
        for _ in range(150):
            obs, *_ = env.step(np.array([0.3, 0.4], np.float32))
        assert env.observation_space.contains(obs)
        assert obs["vx_std"][0] > 0 and obs["vy_std"][0] > 0
        # the observation's sigma is the estimator's (float32 of it)
        estimator = env.get_wrapper_attr("estimator")
        assert obs["vy_std"][0] == np.float32(estimator.sigma[1])
    finally:
        env.close()
    single = gym.make("vvenv/StepSteer-v0", estimator="fnn")
    assert "vy_std" not in single.observation_space.spaces
    single.close()


def test_estimate_csv_has_the_sigma_columns_of_an_ensemble(unseen_dlc, tmp_path, ensemble):
    out = tmp_path / "est.csv"
    assert cli.main(["estimate", "--in", str(unseen_dlc.path), "--vehicle", "compact_suv", "--out", str(out),
                     "--model", "ensemble"]) == 0  # fmt: skip
    header, *rows = out.read_text().splitlines()
    assert header == "time,vx_hat,vy_hat,vx_std,vy_std,fault"
    table = np.array([[float(v) for v in r.split(",")] for r in rows])
    p = ensemble_estimates(ensemble, unseen_dlc)
    # written with 5 decimals: within 5e-6 m/s of the offline values
    for col, key in ((1, "vx_hat"), (2, "vy_hat"), (3, "vx_std"), (4, "vy_std")):
        assert np.max(np.abs(table[:, col] - p[key])) <= 5e-6 + 1e-12, key


def test_a_reported_fault_widens_sigma_and_the_band_still_holds_the_truth(ensemble):
    """A front wheel drops out for 3 s: with the monitor on, sigma is FAULT_SIGMA_FACTOR times wider while the
    fault is reported, and the vx 2-sigma band holds the truth through the fault as often as when healthy."""
    spec = TestSpec("f", "f", "vvenv/DoubleLaneChange-v0", "pickup_truck", "dry", 0.0, 50.0, 0)
    rec = record(spec, faults=(Fault("wheel_dropout", 3.0, 3.0, "fl"),))
    est = OnlineEstimator(ensemble, rec.vehicle, monitor=True)
    plain = OnlineEstimator(ensemble, rec.vehicle)
    sig, plain_sig, active, unwidened = [], [], [], []
    out = []
    for u in rec.inputs:
        out.append(est.step(*u[:4], u[4:]))
        sig.append(est.sigma)
        unwidened.append([ensemble.calibration[s].sigma(est.spread[i]) for i, s in enumerate(("vx", "vy"))])
        active.append(bool(est.monitor.active))
        plain.step(*u[:4], u[4:])
        plain_sig.append(plain.sigma)
    out, sig, active = np.array(out), np.array(sig), np.array(active)
    assert active.any() and not active[: int(2.9 * 100)].any()
    window = active & (rec.time > 3.0) & (rec.time < 6.0)
    error = out[:, 0] - rec.vx
    assert coverage(error[window], sig[window, 0], 2.0) >= 0.95
    healthy = rec.time < 2.9
    unwidened = np.array(unwidened)
    assert np.allclose(sig[window], FAULT_SIGMA_FACTOR * unwidened[window], rtol=1e-12)  # vx and vy
    assert np.allclose(sig[healthy], unwidened[healthy], rtol=1e-12)
    # Without the monitor the dead wheel drags vx_hat off by ~2 m/s, and the members, fed an input none of them
    # saw, disagree: sigma rises tenfold with the error (the ensemble sees the fault even unmasked).
    plain_out, _ = replay(rec, ensemble)
    plain_sig = np.array(plain_sig)
    assert np.mean(np.abs(plain_out[window, 0] - rec.vx[window])) > 1.0
    assert plain_sig[window, 0].mean() > 10 * plain_sig[healthy, 0].mean()


def test_ensemble_file_round_trips_and_bad_files_are_typed_errors(ensemble, tmp_path):
    path = tmp_path / "e.npz"
    ensemble.save(path)
    again = load_estimator(path)
    assert isinstance(again, EnsembleArtifact) and again.calibration == ensemble.calibration
    rng = np.random.default_rng(0)
    x = rng.normal(size=(50, len(ensemble.spec["vx_features"])))
    y = rng.normal(size=(50, len(ensemble.spec["vy_features"])))
    assert np.array_equal(again.members_vx(x), ensemble.members_vx(x))
    # one sample runs the stacked path, a batch each member: the same arithmetic within rounding
    for row_x, row_y, bx, by in zip(x, y, ensemble.members_vx(x).T, ensemble.members_vy(y).T, strict=True):
        assert np.max(np.abs(ensemble.members_vx(row_x) - bx)) < 1e-12
        assert np.max(np.abs(ensemble.members_vy(row_y) - by)) < 1e-12
    data = path.read_bytes()
    (tmp_path / "cut.npz").write_bytes(data[: len(data) // 2])
    with pytest.raises(ArtifactError, match="not a readable"):
        load_estimator(tmp_path / "cut.npz")
    with pytest.raises(ArtifactError, match="is an estimator ensemble"):
        EstimatorArtifact.load(path)  # the one-estimator loader says what the file is
    member = ensemble.members[0]
    other = EstimatorArtifact(
        member.vx, member.vy, member.vx_maxima, member.vy_maxima, {**member.spec, "cutoff_hz": 5.0}, {}
    )
    with pytest.raises(ArtifactError, match="another feature spec"):
        EnsembleArtifact((member, other), ensemble.calibration, {})
    # members of other shapes cannot be stacked: they run one by one, with the same results
    narrow = NumpyFNN(
        (rng.normal(size=(5, x.shape[1])), rng.normal(size=(1, 5))), (np.zeros(5), np.zeros(1)), 0.01, member.vx.mirror
    )
    mixed = EnsembleArtifact(
        (member, EstimatorArtifact(narrow, member.vy, member.vx_maxima, member.vy_maxima, member.spec, {})),
        ensemble.calibration,
        {},
    )
    assert np.max(np.abs(mixed.members_vx(x[0]) - mixed.members_vx(x[:1])[:, 0])) < 1e-12
    with pytest.raises(ArtifactError, match="at least 2 members"):
        EnsembleArtifact((member,), ensemble.calibration, {})
    with pytest.raises(ArtifactError, match="finite and >= 0"):
        Calibration(-0.1, 1.0)


# ------------------------------------------------------------------------------- controllers with sigma
def test_trusted_vy_is_the_gaussian_posterior_mean():
    # prior N(0, p^2), measurement vy with noise sigma: the posterior mean is vy p^2 / (p^2 + sigma^2)
    p = VY_PRIOR_STD
    assert trusted_vy(0.4, 0.0) == 0.4
    assert trusted_vy(0.4, p) == pytest.approx(0.2, rel=1e-12)
    assert trusted_vy(-0.4, 3 * p) == pytest.approx(-0.04, rel=1e-12)
    sigmas = np.linspace(0, 2, 50)
    assert np.all(np.diff([abs(trusted_vy(0.3, s)) for s in sigmas]) < 0)


def test_traction_control_widens_its_threshold_by_the_speeds_two_sigma():
    """A driven wheel at slip 0.07 against the speed estimate: a sure speed (sigma 0) cuts the drive (0.07 >
    0.05); with sigma 1.5 % of the speed the threshold is 0.05 + 2 x 0.015 = 0.08 and the drive stays."""
    car = get_vehicle("pickup_truck")
    v = 20.0
    wheels = np.full(4, v / car.tire_radius)
    for i, share in enumerate(car.drive_shares()):
        if share > 0:
            wheels[i] *= 1.07
    sure, unsure = SpeedController(car), SpeedController(car)
    sure(v, v + 5, 0.01, wheels)
    unsure(v, v + 5, 0.01, wheels, speed_std=0.015 * v)
    assert sure.traction == pytest.approx(0.7) and unsure.traction == 1.0


def test_a_dead_wheel_costs_the_speed_control_on_the_single_estimate_and_not_with_the_monitor():
    """The pickup's double lane change with the front-left wheel sensor dead for 3 s (``fault_control_table``):
    on the single estimator the speed controller holds the speed the dead wheel drags vx_hat to (speed error
    0.24 m/s RMS measured, 0.03 without the fault); on the ensemble with its monitor the wheel is masked and
    the speed error stays what it is without the fault (within 50 %); both complete the course."""
    spec = default_fault_tests()[0]
    cases = {"none": FAULT_CASES["none"], "dropout": FAULT_CASES["wheel_dropout fl 3-6 s"]}
    rows = fault_control_table([spec], cases, progress=False)
    got = {(r["fault"], r["source"]): r for r in rows}
    assert all(r["completed"] for r in rows)
    single = got[("dropout", "estimates")]["speed_error_rms"]
    guarded = got[("dropout", "ensemble + sigma + monitor")]
    assert single > 4 * got[("none", "estimates")]["speed_error_rms"]
    assert guarded["speed_error_rms"] < 1.5 * got[("none", "ensemble + sigma + monitor")]["speed_error_rms"]
    assert guarded["faults_reported"] == {"omega_fl": "dropout"}
    assert 0 < guarded["mean_vx_std"] < 1.0 and 0 < guarded["mean_vy_std"] < 1.0


# ------------------------------------------------------------------------------------ the ensemble pipeline
def test_train_ensemble_never_shows_a_member_its_calibration_cars(tmp_path):
    """A small real run (3 simulation cars + 4 random cars, a step and a sine steer each; 2 members of a few
    epochs): no member trains on a calibration car or on the cars it drops, the calibration is fitted, and the
    same seed draws the same cars. The pipeline's accuracy is measured by ``vvenv ensemble``, not here."""
    cars = ["c_class_sedan", "e_class_suv", "escalade", *random_vehicles(4, 99)]
    specs = [
        TestSpec(f"ens/{row}/{i}", row, env, car, "dry", 0.0, speed, i)
        for i, car in enumerate(cars)
        for row, env, speed in (("step", "vvenv/StepSteer-v0", 60.0), ("sine", "vvenv/SineSteer-v0", 50.0))
    ]
    build_dataset(specs, tmp_path / "data", workers=2, progress=False)
    summary = train_ensemble(
        [tmp_path / "data"], tmp_path / "ens", members=2, seed=3, progress=False, calibration_cars=1,
        dropped_cars=1, epochs=3, samples_per_epoch=20_000, batch=256,
    )  # fmt: skip
    calibration = set(summary["calibration_cars"])
    assert len(calibration) == 1 and not calibration & {"c_class_sedan", "e_class_suv", "escalade"}
    for i, member in enumerate(summary["members"]):
        training = json.loads((tmp_path / "ens" / f"member_{i}" / "training.json").read_text())
        paths = training["train_episodes"] + training["validation_episodes"]  # early stopping sees cars too
        seen = {read_episode(p).metadata["vehicle"] for p in paths}
        assert set(summary["member_training"][i]["training_vehicles"]) <= seen
        assert not seen & calibration and not seen & set(member["left_out"])
        assert {"c_class_sedan", "e_class_suv", "escalade"} <= seen
    ensemble = load_estimator(tmp_path / "ens" / "ensemble.npz")
    assert ensemble.info["calibration_cars"] == summary["calibration_cars"]
    for i, member in enumerate(ensemble.members):  # fit's own artifacts, the same bits as each member's file
        saved = EstimatorArtifact.load(tmp_path / "ens" / f"member_{i}" / "estimator.npz").to_arrays()
        assert member.to_arrays().keys() == saved.keys()
        for key, value in member.to_arrays().items():
            np.testing.assert_array_equal(value, saved[key], err_msg=key)
    assert all(math.isfinite(c.a) and math.isfinite(c.c) for c in ensemble.calibration.values())
    names = [c if isinstance(c, str) else c.name for c in cars]
    assert choose_cars(names, 2, 3, 1, 1) == (summary["calibration_cars"], [m["left_out"] for m in summary["members"]])
    with pytest.raises(DatasetError, match="at least 2 members"):
        train_ensemble([tmp_path / "data"], tmp_path / "one", members=1)
    with pytest.raises(DatasetError, match="fleet cars"):
        choose_cars(names, 2, 3)  # 4 calibration + 4 dropped cars need 9 fleet cars


def test_cli_refuses_options_the_fault_table_ignores_and_a_one_member_ensemble(capsys, tmp_path):
    assert cli.main(["evaluate-online", "--faults", "--limit", "2", "--out", str(tmp_path)]) == 2
    assert "only --surface and --out apply" in capsys.readouterr().err
    assert cli.main(["ensemble", "--data", str(tmp_path), "--members", "1", "--out", str(tmp_path / "e")]) == 2
    assert "at least 2 members" in capsys.readouterr().err
