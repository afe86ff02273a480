"""The paper's features (Eqs. 3, 4, 7) against their closed forms, the input and label filtering, the dataset
checks."""

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from train_common import DT, RECORDED, VEHICLE, _delayed, _episode, _free_rolling, _synthetic_columns

from recorders import read_episode
from train.data import load_episodes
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
    inside in a left turn), the convention the features use (SIDE = +1 left)."""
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
