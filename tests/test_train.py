"""The paper's estimators end to end (Sections 2.1-2.3): features (Eqs. 3, 4, 7), filtering, dataset checks,
the split by test group, the FNN and its numpy artifact, training (one stopping rule for every network) and the
evaluation report (scored against the unfiltered truth). The observer (OBS) has its own tests (test_observer.py)."""

import json
import math
import subprocess
import sys
from dataclasses import fields, replace
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from recorders import Episode, EpisodeRecorder, read_episode, record_test
from train.config import ROBUST_CLIP, ROBUST_PERCENTILE
from train.data import group_key as group_of
from train.data import load_episodes, split_groups
from train.evaluate import ESTIMATORS, estimate_episode, load_model
from train.features import (
    REQUIRED_COLUMNS,
    REQUIRED_VEHICLE,
    SIDE,
    WHEELS,
    DatasetError,
    EpisodeSignals,
    FeatureSpec,
    Scaler,
    check_episode,
    episode_signals,
    vx_feature_names,
    vx_features,
    vy_feature_names,
    vy_features,
)
from train.models import VALIDATION_SAMPLES, make_fnn, numpy_fnn, predict_sequence
from train.observer import TUNING_GRID, ObserverTuning, identify_stiffness, run_ekf, true_stiffness
from train.pipeline import TrainArgs, evaluate, train
from vvenv.estimation import ArtifactError, EstimatorArtifact
from vvenv.estimation.metrics import MIN_PEAK, nrms, rmse, score_episode
from vvenv.scenarios.campaigns import TestSpec
from vvenv.simulator.sensors import SensorConfig
from vvenv.simulator.vehicles import UNSEEN_VEHICLES

# The estimators a model without the rear-axle stiffness input is evaluated with (FNN_ID needs that input).
RUN = set(ESTIMATORS) - {"fnn_id", "fnn_given", "phys", "phys_given"}  # a non-physics model
DT = 0.01
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
VEHICLE = {  # the parameters the features use (c-class-like numbers); equal tracks: one T_w
    "mass": 1500.0,
    "yaw_inertia": 2400.0,
    "lf": 1.2,
    "lr": 1.5,
    "track_front": 1.6,
    "track_rear": 1.6,
    "tire_radius": 0.31,
    "steering_ratio": 15.0,
}
STEP, SINE, DLC = "vvenv/StepSteer-v0", "vvenv/SineSteer-v0", "vvenv/DoubleLaneChange-v0"
RECORDED = (  # (test id, row, env, vehicle, surface, grade [%], speed [km/h]): two campaigns
    ("table2/ss1", "t", STEP, "e_class_suv", "dry", 0.0, 50.0),
    ("table2/ss2", "t", STEP, "c_class_sedan", "wet", 0.0, 40.0),
    ("table2/ss3", "t", STEP, "c_class_sedan", "dry", 2.0, 60.0),
    ("table2/sine1", "t", SINE, "e_class_suv", "dry", 0.0, 50.0),
    ("table2/sine2", "t", SINE, "c_class_sedan", "dry", 0.0, 50.0),
    ("table2/dlc1", "t", DLC, "c_class_sedan", "dry", 0.0, 50.0),
    ("table2/dlc1b", "t", DLC, "c_class_sedan", "dry", 0.0, 50.0),  # a twin of dlc1 (its own seed): one group
    ("table2/dlc2", "t", DLC, "e_class_suv", "wet", 0.0, 40.0),
    ("table2/dlc3", "t", DLC, "e_class_suv", "dry", 0.0, 45.0),
    ("fleet/ss1", "f", STEP, "c_class_sedan", "dry", 0.0, 45.0),
    ("fleet/dlc1", "f", DLC, "e_class_suv", "dry", 0.0, 50.0),
    ("fleet/sine1", "f", SINE, "c_class_sedan", "wet", 0.0, 40.0),
)
UNSEEN = (  # the paper's unseen cars: one with a dry step steer (identifiable), one without
    ("u/ss1", "u", STEP, "midsize_sedan", "dry", 0.0, 50.0),
    ("u/dlc1", "u", DLC, "compact_suv", "dry", 0.0, 50.0),
)
EXTENDED = (  # the extended campaign: an unseen car on snow, a catalog car on wet
    ("x/ss1", "x", STEP, "pickup_truck", "snow", 0.0, 40.0),
    ("x/ss2", "x", STEP, "c_class_sedan", "wet", 0.0, 40.0),
)
SURFACE_GROUP = {"dry": "dry", "wet": "wet", "snow": "snow", "ice": "icy"}
SUMMARY_KEYS = {"episodes", "vx", "vy", "beta_rms_deg", "beta_samples", "limit"}  # of metrics.summarise


# ---------------------------------------------------------------------------------------------- fixtures
def _record(tests, out: Path, first_seed: int) -> Path:
    for seed, (test_id, row, env_id, vehicle, surface, grade, speed) in enumerate(tests, first_seed):
        record_test(TestSpec(test_id, row, env_id, vehicle, surface, grade, speed, seed), out)
    return out


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """Twelve short recordings: a Table 2 campaign (step, sine, DLC; two cars, dry / wet, a grade, twin DLCs)
    and a small fleet campaign."""
    return _record(RECORDED, tmp_path_factory.mktemp("recorded"), 0)


@pytest.fixture(scope="module")
def unseen(tmp_path_factory):
    """Two tests of vehicles not in the training fleet."""
    return _record(UNSEEN, tmp_path_factory.mktemp("unseen"), 20)


@pytest.fixture(scope="module")
def extended(tmp_path_factory):
    """Two tests of the extended campaign."""
    return _record(EXTENDED, tmp_path_factory.mktemp("extended"), 30)


class _Vehicle:
    """What EpisodeRecorder needs of a vehicle when no scene is written: ``to_dict``."""

    def __init__(self, params: dict):
        self.params = params

    def to_dict(self) -> dict:
        return dict(self.params)


def _rewrite(source: Episode, path: Path, data: np.ndarray | None = None, vehicle: dict | None = None) -> Path:
    """A valid vvenv recording (CRCs and all) with the batched signals / vehicle record of ``source`` changed."""
    metadata = {k: v for k, v in source.metadata.items() if k not in ("status", "samples")}
    recorder = EpisodeRecorder(path, metadata, _Vehicle(source.vehicle if vehicle is None else vehicle), SensorConfig())
    assert tuple(c for c, _ in recorder.columns) == source.columns
    recorder.rows = (source.data if data is None else data).tolist()
    recorder.close()
    return path


@pytest.fixture(scope="module")
def bad_folder(recorded, tmp_path_factory):
    """Two readable recordings that must not be trained on: a NaN in vy, and a vehicle record without mass."""
    out = tmp_path_factory.mktemp("bad")
    good = read_episode(recorded / "table2" / "ss1.mcap")
    data = good.data.copy()
    data[100, good.columns.index("vy")] = np.nan
    _rewrite(good, out / "nan_vy.mcap", data=data)
    _rewrite(good, out / "no_mass.mcap", vehicle={k: v for k, v in good.vehicle.items() if k != "mass"})
    return out


@pytest.fixture(scope="module")
def trained(recorded, unseen, extended, bad_folder, tmp_path_factory):
    """A quick training run (the bad recordings in the data too: few epochs of few samples, early stopping
    after 2 stale epochs) and its evaluation on the held-out, unseen and extended tests, with plots."""
    out = tmp_path_factory.mktemp("model")
    args = TrainArgs(
        data=[str(recorded), str(bad_folder)],
        out=str(out),
        epochs=5,
        patience=2,
        samples_per_epoch=2000,
        lr=1e-2,  # a lively rate: validation losses that go up again, so that early stopping happens
        baselines=("obs", "rnn", "gru", "cnn"),
        layers=3,
        width=8,
        test_share=0.3,
        progress=False,
    )
    summary = train(args)
    report = evaluate(
        out, [str(recorded)], unseen_data=[str(unseen)], extended_data=[str(extended)], plots=True, progress=False
    )
    return SimpleNamespace(out=out, args=args, summary=summary, report=report)


# ---------------------------------------------------------------------------------------------- helpers
def _free_rolling(n: int = 300, vehicle: dict = VEHICLE) -> EpisodeSignals:
    """Closed-form signals of a car without slip: vx(t), r(t) polynomial, a_x its backward difference,
    wheel speeds R w_i = vx - s_i (T_w/2) r (s = +1 left, -1 right), a_y = r vx."""
    t = np.arange(n) * DT
    vx = 12.0 + 1.5 * t - 0.4 * t**2 + 0.05 * t**3
    vy = 0.02 * t - 0.01 * t**2
    r = 0.05 + 0.2 * t - 0.08 * t**2
    ax = np.r_[0.0, np.diff(vx)] / DT
    half_track = 0.25 * (vehicle["track_front"] + vehicle["track_rear"])
    omega = (vx[:, None] - np.array(SIDE)[None, :] * half_track * r[:, None]) / vehicle["tire_radius"]
    swa = 0.5 * np.sin(2 * np.pi * 0.7 * t)
    return EpisodeSignals(ax=ax, ay=r * vx, r=r, swa=swa, omega=omega, vx=vx, vy=vy, vehicle=dict(vehicle))


def _delayed(x: np.ndarray, q: int) -> np.ndarray:
    return np.r_[[x[0]] * q, x[:-q]]


def _episode(data: dict, vehicle: dict = VEHICLE, path: str = "/data/synthetic.mcap") -> Episode:
    columns = tuple(data)
    return Episode(
        path=Path(path),
        metadata={"maneuver": "synthetic"},
        vehicle=dict(vehicle),
        sensors={},
        columns=columns,
        units=tuple("-" for _ in columns),
        data=np.column_stack([np.asarray(data[c], dtype=np.float64) for c in columns]),
    )


def _synthetic_columns(n: int = 400) -> dict:
    rng = np.random.default_rng(3)
    t = np.arange(n) * DT
    data = {c: rng.normal(size=n) for c in REQUIRED_COLUMNS}
    data["time"] = t
    return data


# ---------------------------------------------------------------------------------------------- 1. features
def test_vx_features_eq3_closed_form():
    """Eq. (3): a_x, a_x(k-q) (first value held), r, R_eff w_i, w_i(k) - w_i(k-1) (0 at k = 0), and the
    acceleration mismatch a_x - R_eff dw_i/dt - s_i (T_w/2) dr/dt, which cancels exactly (to round-off) for a
    free-rolling car whose a_x is the same backward difference of vx."""
    spec = FeatureSpec(q=6, filter_inputs=False)
    s = _free_rolling()
    f = vx_features(s, spec)
    names = vx_feature_names(spec)
    assert f.shape == (len(s.ax), 15) and len(names) == 15 and len(set(names)) == 15
    col = {name: f[:, i] for i, name in enumerate(names)}
    np.testing.assert_array_equal(col["ax"], s.ax)
    np.testing.assert_array_equal(col["ax_k-6"], _delayed(s.ax, 6))
    np.testing.assert_array_equal(col["r"], s.r)
    for i, w in enumerate(WHEELS):
        np.testing.assert_allclose(col[f"R_w_{w}"], VEHICLE["tire_radius"] * s.omega[:, i], rtol=1e-15)
        np.testing.assert_array_equal(col[f"dw_{w}"], np.r_[0.0, np.diff(s.omega[:, i])])
        np.testing.assert_allclose(col[f"accel_mismatch_{w}"], 0.0, atol=1e-9)
    # the left and right wheels really differ (the cancellation is not trivial): T_w r on each axle
    np.testing.assert_allclose(col["R_w_fr"] - col["R_w_fl"], VEHICLE["track_front"] * s.r, rtol=1e-9)
    # slip shows: a wheel spinning up faster than the body accelerates gives a negative mismatch
    spun = s.omega.copy()
    spun[150:, 3] += np.arange(150) * 0.05  # +5 rad/s^2 on the rear right from k = 150
    m = vx_features(EpisodeSignals(**{**s.__dict__, "omega": spun}), spec)[:, names.index("accel_mismatch_rr")]
    np.testing.assert_allclose(m[151:], -VEHICLE["tire_radius"] * 5.0, rtol=1e-9)
    np.testing.assert_allclose(m[:151], 0.0, atol=1e-9)


def test_vy_features_eq4_closed_form():
    """Eq. (4): m a_x, m a_y, I_z r, I_z r(k-q), delta = SWA / S_ratio, R_eff w_i, a_y - r vx_hat, then the
    history I_z r and m a_y at k - j q for j = 2 .. history + 1."""
    spec = FeatureSpec(q=4, history=3, filter_inputs=False)
    s = _free_rolling()
    vx_hat = s.vx + 0.1 * np.sin(np.arange(len(s.vx)))
    f = vy_features(s, vx_hat, spec)
    names = vy_feature_names(spec)
    assert f.shape == (len(s.ax), 10 + 2 * 3) and len(names) == f.shape[1] and len(set(names)) == len(names)
    col = {name: f[:, i] for i, name in enumerate(names)}
    m, iz = VEHICLE["mass"], VEHICLE["yaw_inertia"]
    np.testing.assert_allclose(col["m_ax"], m * s.ax, rtol=1e-15)
    np.testing.assert_allclose(col["m_ay"], m * s.ay, rtol=1e-15)
    np.testing.assert_allclose(col["Iz_r"], iz * s.r, rtol=1e-15)
    np.testing.assert_allclose(col["Iz_r_k-4"], iz * _delayed(s.r, 4), rtol=1e-15)
    np.testing.assert_allclose(col["delta"], s.swa / VEHICLE["steering_ratio"], rtol=1e-15)
    for i, w in enumerate(WHEELS):
        np.testing.assert_allclose(col[f"R_w_{w}"], VEHICLE["tire_radius"] * s.omega[:, i], rtol=1e-15)
    np.testing.assert_allclose(col["ay_corner"], s.ay - s.r * vx_hat, rtol=1e-12, atol=1e-12)
    # with vx_hat = vx the corner term of a no-slip car is 0 (a_y = r vx)
    np.testing.assert_allclose(vy_features(s, s.vx, spec)[:, names.index("ay_corner")], 0.0, atol=1e-12)
    for j in (2, 3, 4):
        np.testing.assert_allclose(col[f"Iz_r_k-{4 * j}"], iz * _delayed(s.r, 4 * j), rtol=1e-15)
        np.testing.assert_allclose(col[f"m_ay_k-{4 * j}"], m * _delayed(s.ay, 4 * j), rtol=1e-15)
    assert vy_feature_names(FeatureSpec(q=4, history=0)) == vy_feature_names(spec)[:10]
    # kinematic (ours): l_r r and vx_hat delta l_r / L appended, the rest unchanged
    kin = replace(spec, kinematic=True)
    fk = vy_features(s, vx_hat, kin)
    assert vy_feature_names(kin) == [*names, "lr_r", "vy_kin"] and fk.shape == (len(s.ax), f.shape[1] + 2)
    np.testing.assert_array_equal(fk[:, :-2], f)
    lr, wheelbase = VEHICLE["lr"], VEHICLE["lf"] + VEHICLE["lr"]
    np.testing.assert_allclose(fk[:, -2], lr * s.r, rtol=1e-15)
    np.testing.assert_allclose(fk[:, -1], vx_hat * (s.swa / VEHICLE["steering_ratio"]) * lr / wheelbase, rtol=1e-12)


def test_unnormalized_features_are_the_raw_signals():
    """normalized=False (ablation): every vehicle parameter replaced by 1 (T_w = 1 m in the mismatch term)."""
    spec = FeatureSpec(q=8, history=2, normalized=False, filter_inputs=False)
    s = _free_rolling()
    vx_hat = s.vx * 1.01
    fx = vx_features(s, spec)
    fy = vy_features(s, vx_hat, spec)
    cx = {n: fx[:, i] for i, n in enumerate(vx_feature_names(spec))}
    cy = {n: fy[:, i] for i, n in enumerate(vy_feature_names(spec))}
    omega_dot = np.vstack((np.zeros((1, 4)), np.diff(s.omega, axis=0))) / DT
    r_dot = np.r_[0.0, np.diff(s.r)] / DT
    for i, w in enumerate(WHEELS):
        np.testing.assert_array_equal(cx[f"R_w_{w}"], s.omega[:, i])
        np.testing.assert_array_equal(cy[f"R_w_{w}"], s.omega[:, i])
        expected = s.ax - omega_dot[:, i] - SIDE[i] * 0.5 * r_dot
        np.testing.assert_allclose(cx[f"accel_mismatch_{w}"], expected, rtol=1e-12, atol=1e-9)
    for name, raw in (("m_ax", s.ax), ("m_ay", s.ay), ("Iz_r", s.r), ("delta", s.swa), ("Iz_r_k-8", _delayed(s.r, 8))):
        np.testing.assert_array_equal(cy[name], raw)
    np.testing.assert_array_equal(cy["Iz_r_k-24"], _delayed(s.r, 24))
    np.testing.assert_array_equal(cy["m_ay_k-16"], _delayed(s.ay, 16))
    np.testing.assert_array_equal(cy["ay_corner"], s.ay - s.r * vx_hat)
    # the kinematic inputs without the vehicle parameters: l_r = 1 m, L = 2 m
    fk = vy_features(s, vx_hat, replace(spec, kinematic=True))
    np.testing.assert_array_equal(fk[:, -2], s.r)
    np.testing.assert_allclose(fk[:, -1], vx_hat * s.swa / 2.0, rtol=1e-15)


def test_scaler_eq7_divides_by_training_maxima():
    """Eq. (7): the maxima of |feature| over the fit data; all scaled training features in [-1, 1] with each
    feature's extreme at exactly +-1; a new vehicle's features are divided by the same maxima."""
    spec = FeatureSpec(filter_inputs=False)
    other = {**VEHICLE, "mass": 2200.0, "yaw_inertia": 4800.0, "tire_radius": 0.37, "steering_ratio": 17.0}
    fleet = [vy_features(s, s.vx, spec) for s in (_free_rolling(300), _free_rolling(200, other))]
    fit = np.concatenate(fleet)
    scaler = Scaler.fit(fit)
    nonzero = np.abs(fit).max(axis=0) > 0
    np.testing.assert_array_equal(scaler.maxima[nonzero], np.abs(fit).max(axis=0)[nonzero])
    scaled = scaler(fit)
    assert np.all(np.abs(scaled) <= 1.0)
    np.testing.assert_array_equal(np.abs(scaled).max(axis=0)[nonzero], 1.0)
    # a new vehicle: divided by the training maxima, not by its own (so it may exceed 1)
    new = vy_features(_free_rolling(250, {**VEHICLE, "mass": 3000.0, "tire_radius": 0.4}), np.zeros(250), spec)
    np.testing.assert_array_equal(scaler(new), new / scaler.maxima)
    # an all-zero feature is left as is (maximum 1), never divided by 0
    z = Scaler.fit(np.column_stack((np.zeros(5), np.arange(5.0))))
    np.testing.assert_array_equal(z.maxima, [1.0, 4.0])
    # with a mirror permutation: the larger maximum of each pair for both
    pair = Scaler.fit(np.array([[1.0, -3.0, 2.0], [0.5, 1.0, -4.0]]), perm=np.array([1, 0, 2]))
    np.testing.assert_array_equal(pair.maxima, [3.0, 3.0, 4.0])


def test_robust_scaler_percentile_and_clip():
    """The robust variant: the p-th percentile of |x| (numpy's linear interpolation) instead of the maximum,
    the scaled features clipped to +-clip; a spike no longer sets the scale."""
    x = np.column_stack((np.r_[np.arange(1.0, 100.0), 1000.0], -np.linspace(0.0, 2.0, 100)))
    robust = Scaler.fit(x, percentile=90.0, clip=2.0)
    # index 0.9 * 99 = 89.1 of the sorted |x|: 90 + 0.1 (91 - 90), and 2 * 89.1 / 99
    np.testing.assert_allclose(robust.maxima, [90.1, 1.8], rtol=1e-12)
    assert robust.clip == 2.0
    scaled = robust(x)
    np.testing.assert_array_equal(scaled, np.clip(x / robust.maxima, -2.0, 2.0))
    assert scaled[-1, 0] == 2.0 and scaled[50, 0] == pytest.approx(51.0 / 90.1)  # the spike clipped, the rest not
    assert Scaler.fit(x, percentile=100.0).maxima[0] == 1000.0 and math.isinf(Scaler.fit(x).clip)


def test_wheel_sign_convention_matches_the_simulator(recorded):
    """In a recorded steady step steer the rear wheels obey R (w_rl - w_rr) = -T_rear r (the left wheel is
    inside in a left turn), the convention the features and the observer use (SIDE = +1 left)."""
    assert tuple(SIDE) == (1.0, -1.0, 1.0, -1.0)
    for name in ("ss1", "ss2", "ss3"):
        e = read_episode(recorded / "table2" / f"{name}.mcap")
        steady = slice(len(e.data) // 2, None)
        radius, track = e.vehicle["tire_radius"], e.vehicle["track_rear"]
        diff = radius * (e["omega_rl"] - e["omega_rr"])[steady].mean()
        expected = -track * e["yaw_rate"][steady].mean()
        assert abs(expected) > 0.1
        assert diff == pytest.approx(expected, rel=0.2)


# ---------------------------------------------------------------------------------------------- 2. filtering
def test_input_filter_is_causal_with_unit_dc_gain():
    """filter_inputs=True: the inputs' low pass is causal (a changed future sample leaves every earlier output
    unchanged) and has DC gain 1 (a constant passes unchanged, a step settles at its height)."""
    spec = FeatureSpec()
    data = _synthetic_columns()
    base = episode_signals(_episode(data), spec)
    changed = {k: v.copy() for k, v in data.items()}
    for c in ("ax", "ay", "yaw_rate", "steering_wheel_angle", "omega_rr"):
        changed[c][250] += 10.0
    after = episode_signals(_episode(changed), spec)
    for name in ("ax", "ay", "r", "swa", "omega_rr"):
        a = base.omega[:, 3] if name == "omega_rr" else getattr(base, name)
        b = after.omega[:, 3] if name == "omega_rr" else getattr(after, name)
        np.testing.assert_array_equal(a[:250], b[:250])
        assert np.abs(a[250:260] - b[250:260]).max() > 0.01, name
    np.testing.assert_array_equal(base.omega[:, :3], after.omega[:, :3])  # channels are filtered separately
    # DC gain 1
    const = {c: np.full(400, 3.25) for c in REQUIRED_COLUMNS} | {"time": data["time"]}
    s = episode_signals(_episode(const), spec)
    for name in ("ax", "ay", "r", "swa", "omega", "vx", "vy"):
        np.testing.assert_allclose(getattr(s, name), 3.25, rtol=1e-12)
    step = {**const, "ax": np.r_[np.zeros(50), np.full(350, 2.0)]}
    s = episode_signals(_episode(step), spec)
    np.testing.assert_allclose(s.ax[-100:], 2.0, rtol=1e-9)
    np.testing.assert_array_equal(s.ax[:50], 0.0)
    # unfiltered: the raw columns
    raw = episode_signals(_episode(data), FeatureSpec(filter_inputs=False))
    np.testing.assert_array_equal(raw.ax, data["ax"])
    np.testing.assert_array_equal(raw.omega, np.column_stack([data[f"omega_{w}"] for w in WHEELS]))
    np.testing.assert_array_equal(raw.vy, data["vy"])


def test_labels_are_zero_phase_filtered():
    """The labels' filter is zero phase: a symmetric pulse stays centred and symmetric (the causal input
    filter, for contrast, delays it)."""
    n, centre = 401, 200
    t = np.arange(n)
    pulse = np.exp(-0.5 * ((t - centre) / 6.0) ** 2)
    data = {c: np.zeros(n) for c in REQUIRED_COLUMNS} | {"time": t * DT, "vx": pulse, "vy": -pulse, "ax": pulse}
    s = episode_signals(_episode(data), FeatureSpec())
    assert int(np.argmax(s.vx)) == centre and int(np.argmin(s.vy)) == centre
    np.testing.assert_allclose(s.vx[centre - 100 : centre + 101], s.vx[centre - 100 : centre + 101][::-1], atol=1e-9)
    assert 0.5 < s.vx.max() < 1.0  # it is filtered (10 Hz on a 6-sample pulse)
    assert int(np.argmax(s.ax)) > centre  # the causal filter lags


# ---------------------------------------------------------------------------------------------- 3. bad input
def test_check_episode_names_file_and_problem():
    """check_episode raises DatasetError naming the file and the missing column / non-finite column /
    missing vehicle parameter / too short episode; a complete episode passes."""
    data = _synthetic_columns(50)
    check_episode(_episode(data))
    cases = (
        (_episode({k: v for k, v in data.items() if k != "yaw_rate"}, path="/d/missing.mcap"), "yaw_rate"),
        (_episode({**data, "vy": np.r_[data["vy"][:10], np.nan, data["vy"][11:]]}, path="/d/nan.mcap"), "vy"),
        (_episode({**data, "omega_fl": np.r_[np.inf, data["omega_fl"][1:]]}, path="/d/inf.mcap"), "omega_fl"),
        (_episode(data, {k: v for k, v in VEHICLE.items() if k != "mass"}, path="/d/no_mass.mcap"), "mass"),
        (_episode({k: v[:19] for k, v in data.items()}, path="/d/short.mcap"), "19 samples"),
    )
    for episode, problem in cases:
        with pytest.raises(DatasetError) as err:
            check_episode(episode)
        assert str(episode.path) in str(err.value) and problem in str(err.value)
        assert isinstance(err.value, ValueError)
    for p in REQUIRED_VEHICLE:
        with pytest.raises(DatasetError, match=p):
            check_episode(_episode(data, {k: v for k, v in VEHICLE.items() if k != p}))


def test_load_episodes_excludes_and_reports_bad_files(recorded, bad_folder, tmp_path):
    """load_episodes keeps the good recordings and excludes (and reports) the bad ones; a folder of bad
    files only, or a folder that does not exist, is a DatasetError."""
    episodes, excluded = load_episodes([recorded, bad_folder])
    assert len(episodes) == len(RECORDED)
    assert {Path(e.path).relative_to(recorded).with_suffix("").as_posix() for e in episodes} == {
        t for t, *_ in RECORDED
    }
    reasons = {Path(x["file"]).name: x["reason"] for x in excluded}
    assert set(reasons) == {"nan_vy.mcap", "no_mass.mcap"}
    assert "vy" in reasons["nan_vy.mcap"] and str(bad_folder / "nan_vy.mcap") in reasons["nan_vy.mcap"]
    assert "mass" in reasons["no_mass.mcap"] and str(bad_folder / "no_mass.mcap") in reasons["no_mass.mcap"]
    with pytest.raises(DatasetError, match="no usable episodes"):
        load_episodes([bad_folder])
    with pytest.raises(DatasetError, match="does not exist"):
        load_episodes([tmp_path / "nowhere"])
    suv, _ = load_episodes([recorded], exclude_vehicles=("e_class_suv",))
    assert {e.metadata["vehicle"] for e in suv} == {"c_class_sedan"}


# ---------------------------------------------------------------------------------------------- 4. split
def _stub(campaign: str, row: str, i: int, vehicle: str, speed: float, surface: str = "dry", grade: float = 0.0):
    """What split_groups reads of an episode: its path and metadata (test id, row and the test-group fields)."""
    metadata = {"test_id": f"{campaign}/{row}_{i:03d}", "row": row, "vehicle": vehicle}
    metadata |= {"speed_kph": speed, "surface": surface, "grade": grade}
    return SimpleNamespace(path=Path(f"/d/{campaign}/{row}_{i:03d}.mcap"), metadata=metadata)


def _campaign(campaign: str) -> list:
    """Rows with duplicate test groups: "a" 24 groups of 1-3 twins, "b" 4 groups of 3, "c" 2 groups, "d" one."""
    stubs, i = [], 0
    for k, (vehicle, speed, surface) in enumerate(
        (v, s, f) for v in ("car_1", "car_2", "car_3") for s in (40.0, 60.0, 80.0, 100.0) for f in ("dry", "wet")
    ):
        for _ in range(1 + k % 3):  # 1, 2 or 3 tests of the same group (seeds, run-up speeds, directions)
            stubs.append(_stub(campaign, "a", i, vehicle, speed, surface))
            i += 1
    for k in range(12):
        stubs.append(_stub(campaign, "b", i, "car_1", 50.0, "dry", grade=float(k % 4)))
        i += 1
    stubs += [_stub(campaign, "c", i + k, "car_2", 50.0 + 10.0 * (k % 2)) for k in range(4)]
    stubs += [_stub(campaign, "d", i + 4 + k, "car_3", 70.0) for k in range(3)]
    return stubs


def _names(episodes) -> set[str]:
    return {str(e.path) for e in episodes}


def _group_key(e) -> tuple:
    """A test group within its campaign (the split keeps every campaign's groups whole)."""
    return (e.metadata["test_id"].split("/")[0], *group_of(e))


def test_split_holds_out_whole_test_groups():
    """split_groups partitions the tests (none lost, none on both sides) and never separates a test group;
    per row it holds out whole groups, drawn until they hold the row's share (at least one group in a row of 3+
    groups, where the last group drawn took it past the share), none in a row of fewer groups or with share 0;
    the same seed gives the same split whatever the input order, and the seed matters."""
    episodes = _campaign("alpha")
    assert len({group_of(e) for e in episodes}) == 24 + 4 + 2 + 1 < len(episodes)  # there are twins
    kept, held = split_groups(episodes, 0.1, seed=4)
    assert not _names(kept) & _names(held) and len(kept) + len(held) == len(episodes)
    assert _names(kept) | _names(held) == _names(episodes)
    assert not {_group_key(e) for e in kept} & {_group_key(e) for e in held}
    for row in "abcd":
        members = [e for e in episodes if e.metadata["row"] == row]
        groups = {group_of(e) for e in members}
        out = [e for e in held if e.metadata["row"] == row]
        if len(groups) < 3:
            assert not out, row
            continue
        wanted = max(1, math.floor(0.1 * len(members) + 0.5))
        sizes = [sum(group_of(e) == g for e in members) for g in {group_of(e) for e in out}]
        assert len(out) == sum(sizes) >= wanted and len(out) - max(sizes) < wanted, row
    assert {e.metadata["row"] for e in held} == {"a", "b"}
    again = split_groups(list(reversed(episodes)), 0.1, seed=4)  # the order of the input does not matter
    assert (_names(again[0]), _names(again[1])) == (_names(kept), _names(held))
    assert len({frozenset(_names(split_groups(episodes, 0.1, seed)[1])) for seed in range(6)}) > 1  # seed matters
    assert split_groups(episodes, 0.0, seed=4)[1] == []
    # a larger share holds out more whole groups (row a: 48 tests, 0.3 of them: 14 or more)
    big = split_groups(episodes, 0.3, seed=4)[1]
    assert sum(e.metadata["row"] == "a" for e in big) >= 14
    assert not {_group_key(e) for e in big} & {_group_key(e) for e in episodes if str(e.path) not in _names(big)}


def test_split_of_a_campaign_ignores_other_campaigns():
    """Each row draws from its own generator: adding another campaign's tests (even with the same rows and
    groups) or another row leaves the first campaign's split as it was."""
    first = _campaign("alpha")
    alone = split_groups(first, 0.1, seed=7)
    other = _campaign("beta")
    extra_row = [_stub("alpha", "e", 900 + k, "car_1", 30.0 + 10 * k) for k in range(5)]
    for more in (other, extra_row, other + extra_row):
        kept, held = split_groups(first + more, 0.1, seed=7)
        assert _names(kept) & _names(first) == _names(alone[0])
        assert _names(held) & _names(first) == _names(alone[1])
    # and the other campaign's own split is the one it has alone
    kept, held = split_groups(first + other, 0.1, seed=7)
    assert _names(held) & _names(other) == _names(split_groups(other, 0.1, seed=7)[1])


def test_split_of_the_recorded_campaigns(recorded):
    """The recorded campaigns: the twin DLCs always on the same side, the Table 2 row (8 groups, 9 tests) holds
    out 3 tests or more at share 0.3, the fleet row (3 groups) one group, for every seed."""
    real, _ = load_episodes([recorded])
    for seed in range(5):
        kept, held = split_groups(real, 0.3, seed)
        assert not _names(kept) & _names(held) and len(kept) + len(held) == len(real)
        assert not {_group_key(e) for e in kept} & {_group_key(e) for e in held}
        twins = {e.metadata["test_id"] for e in held} & {"table2/dlc1", "table2/dlc1b"}
        assert len(twins) in (0, 2)
        assert sum(e.metadata["row"] == "t" for e in held) >= 3
        assert sum(e.metadata["row"] == "f" for e in held) == 1


# ---------------------------------------------------------------------------------------------- 5. models
def test_make_fnn_architecture():
    """layers x width hidden Linear layers with Leaky ReLU of the given slope, then one linear output."""
    import torch.nn as nn

    model = make_fnn(15, layers=10, width=10, slope=0.02)
    linears = [m for m in model if isinstance(m, nn.Linear)]
    acts = [m for m in model if isinstance(m, nn.LeakyReLU)]
    assert len(linears) == 11 and len(acts) == 10
    assert [(m.in_features, m.out_features) for m in linears] == [(15, 10)] + [(10, 10)] * 9 + [(10, 1)]
    assert all(a.negative_slope == 0.02 for a in acts)
    kinds = [type(m) for m in model]
    assert kinds == [nn.Linear, nn.LeakyReLU] * 10 + [nn.Linear]


def _torch_fnn(n_inputs: int, seed: int, slope: float = 0.01, layers: int = 10):
    import torch

    torch.manual_seed(seed)
    model = make_fnn(n_inputs, layers=layers, width=10, slope=slope)
    for m in model:  # non-zero biases, so that they are checked too
        if isinstance(m, torch.nn.Linear):
            torch.nn.init.uniform_(m.bias, -0.5, 0.5)
    return model.eval()


def test_numpy_fnn_equals_torch():
    """NumpyFNN.from_torch computes the same function as the torch model (float64: within 1e-6; float32
    torch within float32 round-off), for one sample or a batch."""
    import torch

    model = _torch_fnn(15, seed=1, slope=0.05)
    net = numpy_fnn(model, 0.05)
    assert net.parameters == sum(p.numel() for p in model.parameters())
    x = np.random.default_rng(0).normal(0.0, 2.0, size=(500, 15))
    with torch.no_grad():
        y32 = model(torch.as_tensor(x, dtype=torch.float32))[:, 0].double().numpy()
        y64 = model.double()(torch.as_tensor(x))[:, 0].numpy()
    y = net(x)
    assert y.shape == (500,) and y.dtype == np.float64
    np.testing.assert_allclose(y, y64, rtol=0, atol=1e-6)
    np.testing.assert_allclose(y, y32, rtol=1e-4, atol=1e-4)
    assert np.ptp(y) > 0.1  # not a constant function
    assert net(x[7]) == pytest.approx(y[7], abs=1e-12)


def _artifact():
    vx = numpy_fnn(_torch_fnn(15, seed=2), 0.01)
    vy = numpy_fnn(_torch_fnn(18, seed=3, slope=0.03, layers=4), 0.03)
    rng = np.random.default_rng(5)
    spec = {"q": 8, "history": 4, "normalized": True, "filter_inputs": True, "cutoff_hz": 10.0, "rate_hz": 100.0}
    return EstimatorArtifact(vx, vy, rng.uniform(1, 9, 15), rng.uniform(1, 9, 18), spec, {"training_vehicles": ["a"]})


def _npz_with_header(source: Path, target: Path, **changes) -> Path:
    with np.load(source) as z:
        arrays = {k: z[k] for k in z.files}
    header = json.loads(bytes(arrays["header"]).decode()) | changes
    arrays["header"] = np.frombuffer(json.dumps(header).encode(), dtype=np.uint8)
    with open(target, "wb") as f:
        np.savez(f, **arrays)
    return target


def test_artifact_round_trip_and_errors(tmp_path):
    """save / load gives identical arrays, parameters and outputs; a damaged, foreign or newer file is an
    ArtifactError naming the file; the file is small."""
    art = _artifact()
    path = tmp_path / "estimator.npz"
    art.save(path)
    assert path.stat().st_size < 1_000_000
    back = EstimatorArtifact.load(path)
    for a, b in ((art.vx, back.vx), (art.vy, back.vy)):
        assert a.slope == b.slope and len(a.weights) == len(b.weights)
        for wa, wb in zip(a.weights + a.biases, b.weights + b.biases, strict=True):
            assert wa.dtype == wb.dtype and wa.shape == wb.shape
            np.testing.assert_array_equal(wa, wb)
    np.testing.assert_array_equal(back.vx_maxima, art.vx_maxima)
    np.testing.assert_array_equal(back.vy_maxima, art.vy_maxima)
    assert back.spec == art.spec and back.info == art.info
    rng = np.random.default_rng(1)
    x, z = rng.normal(size=(50, 15)), rng.normal(size=(50, 18))
    np.testing.assert_array_equal(back.vx(x), art.vx(x))
    np.testing.assert_array_equal(back.vy(z), art.vy(z))
    back.save(tmp_path / "again.npz")  # saving is deterministic
    assert (tmp_path / "again.npz").read_bytes() == path.read_bytes()

    raw = path.read_bytes()
    bad = {
        "truncated.npz": raw[: len(raw) // 2],
        "garbage.npz": b"this is not an estimator" * 10,
        "empty.npz": b"",
    }
    for name, content in bad.items():
        (tmp_path / name).write_bytes(content)
    np.savez(tmp_path / "no_header.npz", vx_w0=np.zeros(3))
    crafted = [
        _npz_with_header(path, tmp_path / "format.npz", format="other-estimator"),
        _npz_with_header(path, tmp_path / "version.npz", version=2),
        _npz_with_header(path, tmp_path / "layers.npz", layers={"vx": 12, "vy": 4}),
    ]
    expected = {"format.npz": "format", "version.npz": "version 2", "layers.npz": "vx_w11"}
    for p in [tmp_path / n for n in (*bad, "no_header.npz")] + crafted:
        with pytest.raises(ArtifactError) as err:
            EstimatorArtifact.load(p)
        assert str(p) in str(err.value), err.value
        assert expected.get(p.name, "") in str(err.value)
    with pytest.raises(FileNotFoundError):
        EstimatorArtifact.load(tmp_path / "missing.npz")


def test_artifact_scaling_divides_by_maxima_and_clips(tmp_path):
    """scale_vx / scale_vy: Eq. (7) division by the stored maxima, never clipped when spec["clip"] is None or
    absent (the paper's), clipped to +-clip when the model was trained so; the clip survives save / load; the
    estimates of a residual vx network add the wheel velocity back."""
    art = _artifact()
    rng = np.random.default_rng(8)
    x, z = rng.normal(0.0, 30.0, size=(40, 15)), rng.normal(0.0, 30.0, size=(40, 18))
    for spec in (art.spec, {**art.spec, "clip": None}):
        plain = replace(art, spec=spec)
        assert math.isinf(plain.clip)
        np.testing.assert_array_equal(plain.scale_vx(x), x / art.vx_maxima)
        np.testing.assert_array_equal(plain.scale_vy(z), z / art.vy_maxima)
    clipped = replace(art, spec={**art.spec, "clip": 4.0})
    assert np.abs(x / art.vx_maxima).max() > 4.0  # something to clip
    np.testing.assert_array_equal(clipped.scale_vx(x), np.clip(x / art.vx_maxima, -4.0, 4.0))
    np.testing.assert_array_equal(clipped.scale_vy(z), np.clip(z / art.vy_maxima, -4.0, 4.0))
    clipped.save(tmp_path / "clipped.npz")
    back = EstimatorArtifact.load(tmp_path / "clipped.npz")
    assert back.clip == 4.0
    np.testing.assert_array_equal(back.scale_vx(x), clipped.scale_vx(x))
    # estimate_vx / estimate_vy: the networks on the scaled features; a residual vx network's output is the
    # correction to the wheel velocity mean(R_eff w_i) of its (unscaled) inputs
    names = vx_feature_names(FeatureSpec())
    wheel = x[:, [names.index(f"R_w_{w}") for w in WHEELS]].mean(axis=1)
    np.testing.assert_array_equal(clipped.estimate_vx(x), art.vx(np.clip(x / art.vx_maxima, -4.0, 4.0)))
    np.testing.assert_array_equal(clipped.estimate_vy(z), art.vy(np.clip(z / art.vy_maxima, -4.0, 4.0)))
    residual = replace(clipped, spec={**clipped.spec, "residual": True})
    np.testing.assert_allclose(residual.estimate_vx(x), clipped.estimate_vx(x) + wheel, rtol=1e-15, atol=0)


def test_artifact_loads_without_torch(tmp_path):
    """Loading and running the shipped FNNs needs numpy only: torch is never imported."""
    path = tmp_path / "estimator.npz"
    _artifact().save(path)
    code = (
        "import sys\nimport numpy as np\nfrom vvenv.estimation import EstimatorArtifact\n"
        f"a = EstimatorArtifact.load({str(path)!r})\n"
        "y = a.vx(np.ones((3, 15))) + a.vy(np.ones((3, 18)))\n"
        "assert y.shape == (3,)\n"
        "assert 'torch' not in sys.modules, 'torch imported'\n"
        "print('ok')\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "ok"


# ---------------------------------------------------------------------------------------------- 6. metrics
def test_nrms_and_rmse_closed_form():
    """NRMS = 100 RMSE / max|y|: nrms([0, 1, 2], [0, 1, 3]) = 100 sqrt(1/3) / 2; NaN for an all-zero truth."""
    assert nrms(np.array([0.0, 1.0, 2.0]), np.array([0.0, 1.0, 3.0])) == pytest.approx(100 * math.sqrt(1 / 3) / 2)
    assert rmse(np.array([1.0, -1.0]), np.array([4.0, -5.0])) == pytest.approx(math.sqrt((9 + 16) / 2))
    assert nrms(np.array([-4.0, 2.0]), np.array([-4.0, 2.0])) == 0.0
    assert nrms(np.array([-4.0, 2.0]), np.array([-3.0, 3.0])) == pytest.approx(25.0)  # the peak of |y|
    assert math.isnan(nrms(np.zeros(3), np.ones(3)))


# ---------------------------------------------------------------------------------------------- 7. end to end
def _json(path: Path) -> dict:
    return json.loads(path.read_text())


def _spec(art: EstimatorArtifact) -> FeatureSpec:
    return FeatureSpec.from_dict(art.spec)


def test_train_writes_the_model_folder(trained, recorded, bad_folder):
    """train() writes estimator.npz (small, the Eq. (7) maxima of the training features), baselines.pt,
    split.json (train / validation / test by test group) and training.json (the bad recordings excluded and
    reported, the observer's tuning on its grid)."""
    out, args = trained.out, trained.args
    for name in ("estimator.npz", "baselines.pt", "split.json", "training.json"):
        assert (out / name).is_file(), name
    assert (out / "estimator.npz").stat().st_size < 1_000_000
    split, training = _json(out / "split.json"), _json(out / "training.json")
    assert training == json.loads(json.dumps(trained.summary))
    assert split == {
        "train": training["train_episodes"],
        "validation": training["validation_episodes"],
        "test": training["test_episodes"],
    }
    every = split["train"] + split["validation"] + split["test"]
    assert len(set(every)) == len(every) == len(RECORDED) and all(split.values())
    assert {Path(p).relative_to(recorded).with_suffix("").as_posix() for p in every} == {t[0] for t in RECORDED}
    assert {Path(x["file"]).name for x in training["excluded"]} == {"nan_vy.mcap", "no_mass.mcap"}
    assert not any(str(bad_folder) in p for p in every)
    # no validation or held-out test shares a test group (of its campaign) with a training test, nor each other
    episodes = {p: read_episode(p) for p in every}
    sides = {side: {_group_key(episodes[p]) for p in paths} for side, paths in split.items()}
    assert not sides["train"] & sides["validation"] and not sides["train"] & sides["test"]
    assert not sides["validation"] & sides["test"]
    assert training["train_ids"] == [episodes[p].metadata["test_id"] for p in split["train"]]
    assert training["test_ids"] == [episodes[p].metadata["test_id"] for p in split["test"]]
    assert "losses" not in training
    assert set(training["parameters"]) == set(training["budgets"]) == {"fnn", "rnn", "gru", "cnn"}
    train_eps = [episodes[p] for p in split["train"]]
    assert training["samples"] == sum(len(e.data) for e in train_eps)
    # the observer: tuned on (at most 40 of) the training tests, its tuning the best point of its grid
    observer = training["observer"]
    assert set(observer) == {"tuning", "report", "wall_s"} and observer["wall_s"] > 0
    assert set(observer["tuning"]) == {f.name for f in fields(ObserverTuning)}
    assert observer["report"]["best"] == observer["tuning"] and observer["report"]["episodes"] == len(train_eps)
    assert observer["report"]["best_score"] == min(p["score"] for p in observer["report"]["points"])
    for key, values in TUNING_GRID.items():
        point = tuple(observer["tuning"][k] for k in key.split(","))
        assert point in [v if isinstance(v, tuple) else (v,) for v in values], key

    art = EstimatorArtifact.load(out / "estimator.npz")
    spec = _spec(art)
    assert spec == args.features == FeatureSpec(kinematic=True, residual=True)  # the shipped configuration
    assert art.spec["clip"] == (ROBUST_CLIP if args.robust_scaling else None)
    n_vy = 10 + 2 * spec.history + 2 * spec.kinematic
    assert len(art.vx.weights) == len(art.vy.weights) == 4 and art.vx.weights[0].shape == (8, 15)
    assert art.vy.weights[0].shape == (8, n_vy) and art.spec["vx_features"] == vx_feature_names(spec)
    assert art.spec["vy_features"] == vy_feature_names(spec) and len(vy_feature_names(spec)) == n_vy
    assert art.vx.parity == 1.0 and art.vy.parity == -1.0  # symmetric: vx even, vy odd
    assert art.info["training_vehicles"] == training["training_vehicles"]
    assert training["training_vehicles"] == sorted({e.metadata["vehicle"] for e in train_eps})
    # Eq. (7): the stored maxima are those of the training split's features (not of the validation tests;
    # vy: on the vx FNN's estimate), the larger of each mirrored pair for both (symmetric networks); with
    # robust scaling the ROBUST_PERCENTILE of |x| stands for the maximum.
    signals = [episode_signals(e, spec) for e in train_eps]
    fx = [vx_features(s, spec) for s in signals]
    np.testing.assert_array_equal(art.vx_maxima, _training_maxima(fx, art.vx.mirror[0], args))
    fy = [vy_features(s, _fnn_vx(art, f), spec) for s, f in zip(signals, fx, strict=True)]
    np.testing.assert_array_equal(art.vy_maxima, _training_maxima(fy, art.vy.mirror[0], args))
    if args.robust_scaling:  # only a few samples beyond the percentile (those are clipped at ROBUST_CLIP of it)
        beyond = np.mean(np.abs(np.concatenate(fx)) > art.vx_maxima, axis=0)
        assert 0 < beyond.max() <= 2 * (1 - ROBUST_PERCENTILE / 100)


def _training_maxima(features: list[np.ndarray], perm: np.ndarray, args: TrainArgs) -> np.ndarray:
    """Eq. (7)'s scale of each feature over ``features``: max |x| (robust: the ROBUST_PERCENTILE of |x|), the
    larger of each mirrored pair for both."""
    a = np.abs(np.concatenate(features))
    m = np.percentile(a, ROBUST_PERCENTILE, axis=0) if args.robust_scaling else a.max(axis=0)
    return np.maximum(m, m[perm])


def _fnn_vx(art: EstimatorArtifact, fx: np.ndarray) -> np.ndarray:
    """The vx FNN's estimate by its definition: the network on the Eq. (7)-scaled features (clipped at
    spec["clip"] when given), plus the wheel velocity mean(R_eff w_i) for a residual network."""
    clip = np.inf if art.spec.get("clip") is None else art.spec["clip"]
    out = art.vx(np.clip(fx / art.vx_maxima, -clip, clip))
    if art.spec.get("residual"):
        columns = [art.spec["vx_features"].index(f"R_w_{w}") for w in WHEELS]
        out = out + fx[:, columns].mean(axis=1)
    return out


def _fnn_vy(art: EstimatorArtifact, fy: np.ndarray) -> np.ndarray:
    clip = np.inf if art.spec.get("clip") is None else art.spec["clip"]
    return art.vy(np.clip(fy / art.vy_maxima, -clip, clip))


def _validation_mse(log: dict, predict, y: np.ndarray, seed: int) -> float:
    """The MSE of ``predict`` on the validation samples fit_network scores (a random subset of VALIDATION_SAMPLES)."""
    idx = np.random.default_rng(seed).permutation(len(y))[:VALIDATION_SAMPLES]
    return float(np.mean((predict[idx] - y[idx]) ** 2))


def test_every_network_has_the_same_budget_and_stopping_rule(trained):
    """Every network (FNN, RNN, GRU, CNN; vx and vy) ran at most args.epochs epochs of min(samples_per_epoch,
    training samples) samples and stopped by the one rule: early stopping after ``patience`` epochs without a
    better validation loss, the best epoch kept. The kept model's validation MSE, recomputed from the saved
    networks on the validation tests, is the least of its val_loss (not the last epoch's)."""
    out, args = trained.out, trained.args
    training = _json(out / "training.json")
    per_epoch = min(args.samples_per_epoch, training["samples"])
    assert per_epoch == args.samples_per_epoch < training["samples"]  # an epoch is a sample, not the data
    stopped_early = 0
    for est, by in training["budgets"].items():
        assert set(by) == {"vx", "vy"}
        for sig, log in by.items():
            epochs, val = log["epochs"], log["val_loss"]
            assert 1 <= epochs <= args.epochs and len(log["train_loss"]) == len(val) == epochs, (est, sig)
            assert 1 <= log["best_epoch"] <= epochs and log["samples_seen"] == epochs * per_epoch
            assert log["wall_s"] > 0 and np.all(np.isfinite(log["train_loss"] + val)) and min(val) >= 0
            assert log["best_val_mse"] == min(val) and log["best_epoch"] == int(np.argmin(val)) + 1
            stale = epochs - log["best_epoch"]  # epochs after the best one
            assert stale <= args.patience and (epochs == args.epochs or stale == args.patience), (est, sig)
            stopped_early += epochs < args.epochs
    assert stopped_early  # the rule is exercised, not only the cap
    # recompute each kept network's validation loss from the model folder
    art = EstimatorArtifact.load(out / "estimator.npz")
    baselines = load_model(out)[2]
    spec = _spec(art)
    val = [episode_signals(read_episode(p), spec) for p in training["validation_episodes"]]
    fx = [vx_features(s, spec) for s in val]
    fy = [vy_features(s, _fnn_vx(art, f), spec) for s, f in zip(val, fx, strict=True)]
    y = {"vx": np.concatenate([s.vx for s in val]), "vy": np.concatenate([s.vy for s in val])}  # the labels
    fnn = {"vx": np.concatenate([_fnn_vx(art, f) for f in fx]), "vy": _fnn_vy(art, np.concatenate(fy))}
    predictions = {"fnn": fnn}
    # the baselines learn what the FNN's network does (the residual too) on the same scaled features
    prior = [_fnn_vx(art, f) - art.vx(art.scale_vx(f)) for f in fx]
    for kind, (mx, my) in baselines.items():
        vx_hat = [predict_sequence(mx, art.scale_vx(f), args.window) + p for f, p in zip(fx, prior, strict=True)]
        vy_hat = [predict_sequence(my, art.scale_vy(f), args.window) for f in fy]
        predictions[kind] = {"vx": np.concatenate(vx_hat), "vy": np.concatenate(vy_hat)}
    assert set(predictions) == set(training["budgets"])
    not_last = 0
    for est, by in predictions.items():
        for sig, prediction in by.items():
            log = training["budgets"][est][sig]
            mse = _validation_mse(log, prediction, y[sig], args.seed + (sig == "vy"))
            assert mse == pytest.approx(log["best_val_mse"], rel=1e-4), (est, sig)
            if log["val_loss"][-1] > log["best_val_mse"] * 1.001:  # the last epoch was worse: it was not kept
                assert mse != pytest.approx(log["val_loss"][-1], rel=1e-4), (est, sig)
                not_last += 1
    assert not_last  # some network's kept epoch is not its last one


def _expected_groups(episode, kind: str) -> list[str]:
    """The report groups of an evaluated test, from its metadata (the rules of the report)."""
    m = episode.metadata
    surface = SURFACE_GROUP[m["surface"]]
    if kind == "unseen":
        return ["unseen"]
    if kind == "extended":
        return [
            "extended",
            f"extended/{surface}",
            "extended/" + ("unseen" if m["vehicle"] in UNSEEN_VEHICLES else "random") + " cars",
        ]
    if not m["test_id"].startswith("table2/"):
        return ["heldout (fleet)"]
    groups = ["heldout", f"heldout/{surface}"]
    groups += ["heldout/dlc"] if "lane_change" in m["maneuver"] else []
    groups += [f"heldout/{m['maneuver']}"] if m["maneuver"] in ("step_steer", "sine_steer") else []
    return groups + (["heldout/grade"] if m["grade"] != 0 else [])


def _evaluated(trained, unseen, extended) -> list[tuple]:
    """(episode, kind) of every test the report scores: the held-out tests, the unseen and extended ones."""
    split = _json(trained.out / "split.json")
    out = [(read_episode(p), "heldout") for p in split["test"]]
    for kind, folder, tests in (("unseen", unseen, UNSEEN), ("extended", extended, EXTENDED)):
        out += [(read_episode(folder / f"{t[0]}.mcap"), kind) for t in tests]
    return out


def _identifiable(trained) -> set[str]:
    """The cars with a dry, flat step or sine steer that is not a held-out test: those OBS_ID can identify."""
    test_ids = set(_json(trained.out / "training.json")["test_ids"])
    tests = [t for t in RECORDED + UNSEEN + EXTENDED if t[0] not in test_ids]
    return {t[3] for t in tests if t[2] in (STEP, SINE) and t[4] == "dry" and t[5] == 0.0}


def test_evaluate_report_contract(trained, unseen, extended):
    """evaluate() writes report.json: scores[est][group] (metrics.summarise) for every estimator and group, the
    groups counted from the tests' metadata, OBS_ID's unidentifiable cars counted in not_scored; the group
    statistics are those of the per-episode rows (NRMS mean / std, pooled RMSE and NRMS over the samples, the
    dynamic episodes), all against the unfiltered truth (NAIVE's vy RMSE is the rms of the recorded vy);
    report.md; one PNG per manoeuvre and campaign."""
    out, report = trained.out, trained.report
    assert json.loads((out / "report.json").read_text()) == json.loads(json.dumps(report))
    training = _json(out / "training.json")
    evaluated = _evaluated(trained, unseen, extended)
    expected = {e.metadata["test_id"]: _expected_groups(e, kind) for e, kind in evaluated}
    counts: dict[str, int] = {}
    for groups in expected.values():
        for g in groups:
            counts[g] = counts.get(g, 0) + 1
    assert counts["heldout"] >= 3 and counts["heldout (fleet)"] == 1 and counts["unseen"] == 2
    assert counts["extended"] == 2 and counts["extended/unseen cars"] == counts["extended/random cars"] == 1
    assert sorted(report["groups"]) == sorted(counts) and report["groups"][0] == "heldout"
    first = [g.split("/")[0] == "heldout" for g in report["groups"]]  # the Table 2 groups come first
    assert first == sorted(first, reverse=True)
    assert ESTIMATORS == (
        "fnn", "fnn_id", "fnn_given", "phys", "phys_given", "naive", "naive_undriven", "lr_r", "kf", "kf_given",
        "obs", "obs_id", "rnn", "gru", "cnn",
    )  # fmt: skip
    assert set(report["scores"]) == RUN
    identified = _identifiable(trained)
    assert set(report["observer"]["identified_stiffness"]) == identified
    assert report["observer"]["tuning"] == training["observer"]["tuning"]
    vehicles = {e.metadata["test_id"]: e.metadata["vehicle"] for e, _ in evaluated}
    # An episode that is its car's only identification test is never scored with a fit to itself.
    left_out = report["observer"]["left_out_stiffness"]
    scorable = {t for t in vehicles if vehicles[t] in identified and left_out.get(t, ()) is not None}
    for est in RUN:
        for g, n in counts.items():
            lost = sum(g in groups and t not in scorable for t, groups in expected.items())
            lost = lost if est == "obs_id" else 0
            assert report["not_scored"].get(est, {}).get(g, 0) == lost, (est, g)
            if n > lost:
                summary = report["scores"][est][g]
                assert summary["episodes"] == n - lost and set(summary) == SUMMARY_KEYS
            else:
                assert g not in report["scores"][est]
    assert set(report["not_scored"]) == {"obs_id"} and report["not_scored"]["obs_id"]["unseen"] == 2

    # group statistics are those of the per-episode rows, and of the episodes' own (unfiltered) truth
    rows = {r["test_id"]: r for r in report["episodes"]}
    assert len(rows) == len(report["episodes"]) == len(evaluated)
    episodes = {e.metadata["test_id"]: e for e, _ in evaluated}
    for t, row in rows.items():
        assert row["groups"] == expected[t] and row["file"] == str(episodes[t].path)
        assert set(row) - {"file", "test_id", "groups", "maneuver", "vehicle"} == (
            RUN if t in scorable else RUN - {"obs_id"}
        )
    undefined_seen = dynamic_seen = 0
    for est, by in report["scores"].items():
        for g, summary in by.items():
            members = [t for t, r in rows.items() if g in r["groups"] and est in r]
            assert len(members) == summary["episodes"]
            moving = sum(int(np.count_nonzero(episodes[t]["vx"] > 5.0)) for t in members)
            assert summary["beta_samples"] == moving and summary["beta_rms_deg"] >= 0
            for sig in ("vx", "vy"):
                d = summary[sig]
                # NRMS is undefined (nan) where the truth's peak is below MIN_PEAK (vy of a gentle DLC) and
                # left out of the mean; those episodes still count in the pooled RMSE
                for t in members:
                    undefined = np.abs(episodes[t][sig]).max() < MIN_PEAK
                    assert (rows[t][est][sig]["nrms"] is None) == undefined, (t, est, sig)  # null in strict JSON
                values = [rows[t][est][sig]["nrms"] for t in members if rows[t][est][sig]["nrms"] is not None]
                assert d["nrms"]["n"] == len(values)
                undefined_seen += len(values) < len(members)
                if values:
                    assert d["nrms"]["mean"] == pytest.approx(np.mean(values), rel=1e-12)
                    assert d["nrms"]["std"] == pytest.approx(np.std(values), rel=1e-9, abs=1e-12)
                else:
                    assert d["nrms"] == {"mean": None, "std": None, "n": 0}
                n = np.array([len(episodes[t].data) for t in members])
                pooled = math.sqrt(
                    sum(rows[t][est][sig]["rmse"] ** 2 * k for t, k in zip(members, n, strict=True)) / n.sum()
                )
                peak = max(float(np.abs(episodes[t][sig]).max()) for t in members)
                assert d["rmse"] == pytest.approx(pooled, rel=1e-9)
                if peak >= MIN_PEAK:
                    assert d["pooled_nrms"] == pytest.approx(100.0 * pooled / peak, rel=1e-9)
                else:  # a group of gentle DLCs only: no peak to normalise by
                    assert d["pooled_nrms"] is None
                dynamic = [rows[t][est][sig]["nrms"] for t in members if np.abs(episodes[t]["vy"]).max() >= 0.3]
                assert d["nrms_dynamic"]["n"] == len(dynamic)
                if dynamic:
                    assert d["nrms_dynamic"]["mean"] == pytest.approx(np.mean(dynamic), rel=1e-12)
                    dynamic_seen += 1
    assert undefined_seen and dynamic_seen  # both rules are exercised
    # NAIVE is what it says, against the unfiltered truth: vy = 0 scores the rms of the recorded vy, vx the
    # error of the mean R_eff omega_i; the filtered labels would score otherwise
    art = EstimatorArtifact.load(out / "estimator.npz")
    differs = 0
    for t, e in episodes.items():
        rms_vy = float(np.sqrt(np.mean(e["vy"] ** 2)))
        assert rows[t]["naive"]["vy"]["rmse"] == pytest.approx(rms_vy, rel=1e-12)
        wheels = e.select([f"omega_{w}" for w in WHEELS]).mean(axis=1) * e.vehicle["tire_radius"]
        assert rows[t]["naive"]["vx"]["rmse"] == pytest.approx(rmse(e["vx"], wheels), rel=1e-12)
        labels = episode_signals(e, _spec(art)).vy
        differs += abs(float(np.sqrt(np.mean(labels**2))) - rms_vy) > 1e-9 * rms_vy
    assert differs
    # what the report carries over from training
    assert report["split"] == training["split"] and "unfiltered" in report["truth"]
    for est, by in training["budgets"].items():
        for sig, log in by.items():
            assert report["budgets"][est][sig] == {
                k: log[k] for k in ("epochs", "best_epoch", "samples_seen", "wall_s")
            }
    assert report["training"]["validation_episodes"] == len(training["validation_episodes"])
    assert report["training"]["test_episodes"] == len(training["test_episodes"])
    md = (out / "report.md").read_text()
    assert md.startswith("# Velocity estimators") and all(f"| {g} |" in md for g in report["groups"])
    assert all(e.upper() in md for e in RUN) and "could not score" in md
    pngs = sorted(out.glob("*.png"))
    keys = {e.metadata["maneuver"] + ("" if kind == "heldout" else f" ({kind})") for e, kind in evaluated}
    assert len(pngs) == len(keys)  # one per manoeuvre of the held-out tests, and per manoeuvre of each campaign
    for p in pngs:
        assert p.read_bytes()[:8] == PNG_SIGNATURE, p


def test_report_recomputed_from_predictions(trained, recorded, unseen, extended):
    """The per-episode NRMS / RMSE in report.json are those of the model's own predictions (estimate_episode)
    against the unfiltered truth; the FNN's features are scaled by the stored training maxima (Eq. 7, also for
    unseen cars), OBS is the EKF with the car's true stiffness and OBS_ID the one with the identified stiffness
    (the fit of identify_stiffness on the car's own dry steering tests), absent for a car without them; a
    one-test group's summary is summarise() of that test's score."""
    from vvenv.estimation.metrics import summarise

    out, report = trained.out, trained.report
    art = EstimatorArtifact.load(out / "estimator.npz")
    training = _json(out / "training.json")
    baselines = load_model(out)[2]
    identified = {k: tuple(v) for k, v in report["observer"]["identified_stiffness"].items()}
    left_out = {k: v and tuple(v) for k, v in report["observer"]["left_out_stiffness"].items()}
    observer = {
        "tuning": ObserverTuning(**training["observer"]["tuning"]),
        "identified": identified,
        "left_out": left_out,
    }
    rows = {r["test_id"]: r for r in report["episodes"]}
    spec = _spec(art)
    split = _json(out / "split.json")
    paths = [split["test"][0], split["test"][-1]] + [str(unseen / f"{t[0]}.mcap") for t in UNSEEN]
    paths.append(str(extended / f"{EXTENDED[0][0]}.mcap"))
    for path in paths:
        episode = read_episode(path)
        estimates, s = estimate_episode(episode, art, baselines, observer, training["args"]["window"])
        vehicle = episode.metadata["vehicle"]
        has_id = vehicle in identified and left_out.get(episode.metadata["test_id"], ()) is not None
        assert set(estimates) == (RUN if has_id else RUN - {"obs_id"})
        vx, vy = episode["vx"], episode["vy"]  # the recorded truth, unfiltered
        np.testing.assert_array_equal(s.truth[0], vx)
        np.testing.assert_array_equal(s.truth[1], vy)
        row = rows[episode.metadata["test_id"]]
        for est, (vx_hat, vy_hat) in estimates.items():
            assert vx_hat.shape == vy_hat.shape == vx.shape
            for sig, truth, hat in (("vx", vx, vx_hat), ("vy", vy, vy_hat)):
                expected = nrms(truth, hat)  # undefined (nan) is null in the strict JSON report
                got = math.nan if row[est][sig]["nrms"] is None else row[est][sig]["nrms"]
                assert got == pytest.approx(expected, rel=1e-9, nan_ok=True), (est, sig)
                assert row[est][sig]["rmse"] == pytest.approx(rmse(truth, hat), rel=1e-9), (est, sig)
        # Eq. (7): divided by the training maxima (clipped as trained), vy on the vx FNN's estimate
        vx_fnn = _fnn_vx(art, vx_features(s, spec))
        np.testing.assert_array_equal(estimates["fnn"][0], vx_fnn)
        np.testing.assert_array_equal(estimates["fnn"][1], _fnn_vy(art, vy_features(s, vx_fnn, spec)))
        np.testing.assert_array_equal(estimates["naive"][1], 0.0)
        # the undriven axle: the rear pair of a front-drive car, the front pair of a rear-drive one, else all four
        pairs = {"fwd": ["omega_rl", "omega_rr"], "rwd": ["omega_fl", "omega_fr"]}
        drive = episode.vehicle["drivetrain"]
        cols = pairs.get(drive, ["omega_fl", "omega_fr", "omega_rl", "omega_rr"])
        undriven = episode.select(cols).mean(axis=1) * episode.vehicle["tire_radius"]
        np.testing.assert_allclose(estimates["naive_undriven"][0], undriven, rtol=1e-15)
        np.testing.assert_array_equal(estimates["naive_undriven"][1], 0.0)
        own = left_out.get(episode.metadata["test_id"], identified.get(vehicle))  # never a fit to this episode
        for est, stiffness in (("obs", true_stiffness(episode.vehicle)), ("obs_id", own)):
            if stiffness is not None:
                want = run_ekf(s, stiffness, observer["tuning"])
                np.testing.assert_array_equal(np.stack(estimates[est]), np.stack(want))
        if path.endswith(f"{EXTENDED[0][0]}.mcap"):  # the only test of "extended/unseen cars"
            for est, (vx_hat, vy_hat) in estimates.items():
                one = summarise([score_episode(vx, vy, vx_hat, vy_hat)])
                assert json.loads(json.dumps(one)) == report["scores"][est]["extended/unseen cars"], est
    # u/ss1 is its car's only identification test: the car is identified (for its other tests), but u/ss1 itself
    # is never scored with a fit to itself; u/dlc1's car has no identification test at all.
    assert rows["u/ss1"]["groups"] == ["unseen"] and left_out["u/ss1"] is None and "obs_id" not in rows["u/ss1"]
    assert "obs_id" not in rows["u/dlc1"]
    # the identified stiffness of a training car: identify_stiffness on its dry flat step / sine tests not held out
    test_ids = set(training["test_ids"])
    car = sorted(set(identified) & set(training["training_vehicles"]))[0]
    tests = [t for t in RECORDED if t[0] not in test_ids and t[3] == car and t[2] in (STEP, SINE)]
    tests = [t for t in tests if t[4] == "dry" and t[5] == 0.0]
    signals = [episode_signals(read_episode(recorded / f"{t[0]}.mcap"), spec) for t in tests]
    assert identified[car] == pytest.approx(identify_stiffness(signals), rel=1e-6)
