"""The rear-axle filter (vvenv.estimation.rear_axle) against closed forms, a simulated car, its C twin and the real
race car."""

import json
import math
import warnings

import numpy as np
import pytest
import scipy.signal
from single_track import VEHICLE, bicycle_episode
from toolchain import CC

from train.real_logs import DEFAULT_REAL, _read_piece
from vvenv.errors import InvalidParameterError
from vvenv.estimation.features import INPUT_SIGNALS
from vvenv.estimation.filter_estimator import FilterEstimator, filter_log
from vvenv.estimation.kalman import with_stiffness
from vvenv.estimation.rear_axle import (
    PRIOR_REL_STD,
    RearAxleFilter,
    RearAxleTuning,
    butterworth_highpass,
    explained_logs,
    pooled_rear_stiffness,
)
from vvenv.estimation.vehicle import EstimatorVehicle
from vvenv.estimation.wheel_speed import mean_wheel_vx

RACE_CAR = json.loads((DEFAULT_REAL / "ferrari_250lm.json").read_text())
rmse = lambda e: float(np.sqrt(np.mean(np.square(e))))  # noqa: E731


def test_the_highpass_is_scipys_butterworth():
    """The closed-form bilinear Butterworth against scipy.signal.butter at cut-offs from 0.05 Hz to 0.4 fs:
    1e-12 relative (a few roundings of the tangent)."""
    for cutoff, rate in ((0.05, 100.0), (0.3, 100.0), (2.0, 50.0), (40.0, 100.0)):
        b, a = scipy.signal.butter(2, cutoff, "highpass", fs=rate)
        b0, b1, b2, a1, a2 = butterworth_highpass(cutoff, rate)
        np.testing.assert_allclose([b0, b1, b2, a1, a2], [*b, *a[1:]], rtol=1e-12, atol=1e-15)
    with pytest.raises(InvalidParameterError, match="cut-off"):
        butterworth_highpass(50.0, 100.0)


def test_steady_cornering_gives_the_single_track_closed_form():
    """Constant speed and yaw rate, a_y = r vx: vy settles on the single-track model's steady state (Gillespie
    ch. 6: alpha_r = m_r vx r / C_r) with the brush model's first saturation term (Pacejka section 3.2: tan alpha =
    F / C (1 + |F| / (3 mu F_z)), F / F_z = r vx / g): vy = l_r r - m_r vx^2 r (1 + |r vx| / (3 mu g)) / C_r with
    the given C_r (given without a std: held; the identification has its own test), to 1e-9 m/s after 30 s (the
    lag's fixed point), at 0.3 g and at 0.9 g, where the term is 1.10x and 1.31x the linear axle's slip. Neither
    vy = 0 nor l_r r nor the linear axle is within 0.01 m/s of it. Against the physics it stands for, the brush
    axle's exact steady state (its force m_r r vx inverted: tan alpha = 3 mu F_z / C (1 - (1 - |F| / (mu F_z))^(1/3))),
    it is closer than the linear axle at both."""
    car = with_stiffness(EstimatorVehicle.load(VEHICLE), 90_000.0, 100_000.0)
    m_r = car.mass * car.lf / car.wheelbase
    for vx, r in ((20.0, 0.15), (25.0, 0.353)):
        f = RearAxleFilter(car)
        for _ in range(3000):
            vy, vy_std = f.step(vx, 0.0, r, r * vx)
        linear = m_r * vx * vx * r / 100_000.0
        closed_form = car.lr * r - linear * (1.0 + abs(r * vx) / (3.0 * 1.0 * 9.80665))
        assert vy == pytest.approx(closed_form, abs=1e-9)
        assert min(abs(closed_form), abs(closed_form - car.lr * r), abs(closed_form - (car.lr * r - linear))) > 0.01
        load = m_r * 9.80665
        utilisation = m_r * r * vx / load
        brush = car.lr * r - vx * 3.0 * load / 100_000.0 * (1.0 - (1.0 - utilisation) ** (1.0 / 3.0))
        assert abs(vy - brush) < abs(car.lr * r - linear - brush)
    assert vy_std > 0


def test_the_stiffness_is_identified_from_a_cold_start_on_a_simulated_car():
    """The single-track model (tests/single_track.py, exact RK4) with brush-model axles on a dry road (mu = 1; at
    0.4-0.55 g a linear tire is no tire) at 20 m/s, steered by three sines at 0.2-1.1 Hz (peak a_y 3.8-5.4 m/s^2),
    a 0.5 m/s^2 accelerometer offset: from the per-load prior (C_r 109 kN/rad) the identified small-slip C_r is
    within 15 % of the car's after 10 s, for a car 0.64x and 1.8x the prior. The 15 %: the quasi-static model's own
    error at these frequencies, since F_yr = m_r r vx leaves out m_r dvy/dt and I_z dr/dt / L, and the brush
    model's higher terms. The prior alone would be 56 % and 45 % off."""
    car = EstimatorVehicle.load(VEHICLE)
    prior = car.prior_stiffness[1]

    def delta(t):
        w = 2 * math.pi * t
        return math.radians(1.5) * (math.sin(0.2 * w) + 0.6 * math.sin(0.53 * w + 1) + 0.4 * math.sin(1.1 * w + 2))

    for stiffness in ((60e3, 70e3), (150e3, 200e3)):
        episode = bicycle_episode(20.0, delta, 12.0, stiffness=stiffness, mu=1.0)
        vx = mean_wheel_vx(episode.omega, car.tire_radius)
        f = RearAxleFilter(car)
        for i, (v, r, ay) in enumerate(zip(vx, episode.r, episode.ay + 0.5, strict=True)):
            f.step(v, 0.0, r, ay)
            if i == 1000:
                assert f.rear_stiffness[0] == pytest.approx(stiffness[1], rel=0.15)
        assert abs(prior / stiffness[1] - 1) > 0.4  # the prior alone fails the bound


def test_numpy_and_c_agree_bit_for_bit_and_step_equals_the_blocks():
    """The whole real race lap with a wheel drop-out: the compiled filter (c/rear_axle.c, -ffp-contract=off) gives
    the bits of the numpy reference, and ``step`` per sample the bits of ``run_all`` on the block: vx, vy, vy_std
    and the declared stiffness columns (C_f, C_r in use and their std [N/rad]; C_f at the prior's ratio C_f / C_r)."""
    c = _read_piece(DEFAULT_REAL / "ferrari_250lm__lap_00.csv.gz")
    u = np.stack([c[s] for s in INPUT_SIGNALS], axis=1)
    u[1500:1700, 4:8] = 0.0
    numpy_filter = FilterEstimator(RACE_CAR, core="rear_axle", backend="numpy")
    reference, _ = numpy_filter.run_all(u)
    assert numpy_filter.outputs.columns == ("vy_std", "c_front", "c_rear", "c_front_std", "c_rear_std")
    stepper = FilterEstimator(RACE_CAR, core="rear_axle", backend="numpy")
    steps = []
    for row in u[:3000]:
        estimate = stepper.step(*row[:4], row[4:])
        k = estimate.stiffness
        steps.append((*estimate, estimate.sigma[1], k.front, k.rear, k.front_std, k.rear_std))
    assert np.array_equal(np.array(steps), reference[:3000])
    assert (reference[-1, 4], reference[-1, 6]) == numpy_filter.kf.rear_stiffness
    prior_f, prior_r = EstimatorVehicle.load(RACE_CAR).prior_stiffness
    np.testing.assert_allclose(reference[:, 3] / reference[:, 4], prior_f / prior_r, rtol=1e-12)
    if CC is None:
        pytest.skip("no C compiler: the numpy filter ran")
    compiled = FilterEstimator(RACE_CAR, core="rear_axle", backend="compiled")
    block, _ = compiled.run_all(u)
    assert compiled.backend == "compiled"
    assert np.array_equal(block, reference)
    assert compiled.kf.rear_stiffness == numpy_filter.kf.rear_stiffness


def test_beats_the_reference_filter_and_the_trivial_estimates_on_the_real_race_car():
    """The 11 pieces of the Ferrari 250 LM (tests/fixtures/real), each from a cold start, no stiffness given:
    pooled vy RMSE at most the 0.345 m/s of the linear KF *given* the published stiffness (tests/fixtures/real/
    README.md) and under half of vy = 0's (0.744); l_r r scores 0.998, vy = 0 0.744: both fail. Each piece's
    identified C_r within 25 % of the batch least-squares fit of the filter's own axle model (steady state, brush
    saturation term) to the GNSS-INS truth of all pieces above 5 m/s (109 kN/rad; the linear axle's fit gives 86)."""
    pieces = [_read_piece(path) for path in sorted(DEFAULT_REAL.glob("*.csv.gz"))]
    m_r = RACE_CAR["mass"] * RACE_CAR["lf"] / (RACE_CAR["lf"] + RACE_CAR["lr"])
    x, y = [], []
    for c in pieces:
        moving = c["vx"] > 5.0
        vx, r = c["vx"][moving], c["yaw_rate"][moving]
        x.append(m_r * vx * vx * r * (1.0 + np.abs(r * vx) / (3.0 * 9.80665)))
        y.append(RACE_CAR["lr"] * r - c["vy"][moving])
    x, y = np.concatenate(x), np.concatenate(y)
    batch = float(x @ x / (x @ y))  # C_r [N/rad] of the least-squares theta
    errors, zero, kinematic = [], [], []
    for c in pieces:
        estimator = FilterEstimator(RACE_CAR, core="rear_axle")
        out, _ = estimator.run_all(np.stack([c[s] for s in INPUT_SIGNALS], axis=1))
        errors.append(out[:, 1] - c["vy"])
        zero.append(c["vy"])
        kinematic.append(RACE_CAR["lr"] * c["yaw_rate"] - c["vy"])
        assert estimator.kf.rear_stiffness[0] == pytest.approx(batch, rel=0.25)
    pooled = rmse(np.concatenate(errors))
    assert rmse(np.concatenate(zero)) > 0.345 and rmse(np.concatenate(kinematic)) > 0.345
    assert pooled <= 0.345 and pooled < 0.5 * rmse(np.concatenate(zero))


def test_vy_std_covers_the_real_race_laps_without_being_uselessly_wide():
    """vy_std on the 11 race laps, each from a cold start (nothing of this car fitted: slip_std comes from the
    simulated fleet): at least 90 % of the samples within 2 sigma and 60 % within 1 (the Gaussian's 95 / 68 %;
    measured 97 / 87 %: the 1-sigma share is above the Gaussian's, the sigma errs wide here), and its RMS below 3.5x
    the RMS error (measured 2.8x; before the unexplained share scaled the slip term it was 5x: such a band tells
    nothing)."""
    errors, sigmas = [], []
    for path in sorted(DEFAULT_REAL.glob("*.csv.gz")):
        c = _read_piece(path)
        out, _ = FilterEstimator(RACE_CAR, core="rear_axle").run_all(np.stack([c[s] for s in INPUT_SIGNALS], axis=1))
        errors.append(out[:, 1] - c["vy"])
        sigmas.append(out[:, 2])
    e, sigma = np.concatenate(errors), np.concatenate(sigmas)
    z = np.abs(e) / sigma
    assert np.mean(z < 2.0) >= 0.90 and np.mean(z < 1.0) >= 0.60
    assert rmse(sigma) < 3.5 * rmse(e)


def test_a_biased_accelerometer_moves_vy_by_less_than_2_cm_per_s():
    """A 0.5 m/s^2 offset on a_y over the first four real race laps: vy moves by less than 0.02 m/s at any sample
    (measured at most 0.012): the offset's ramp in the integral of a_y - r vx is removed by the high-pass, and vy
    itself is read from the gyro. An integrator of a_y - r vx would drift by 0.5 m/s every second."""
    for path in sorted(DEFAULT_REAL.glob("*.csv.gz"))[:4]:
        c = _read_piece(path)
        clean = filter_log(RACE_CAR, c, core="rear_axle")
        biased = filter_log(RACE_CAR, dict(c, ay=c["ay"] + 0.5), core="rear_axle")
        assert np.abs(biased["vy"] - clean["vy"]).max() < 0.02


def test_a_log_the_model_explains_exactly_stays_finite_in_numpy_and_c():
    """Driving straight at 15 m/s with r and a_y exactly 0 (a quantised log): every innovation is 0, and R is floored
    at the gyro's (l_r r_std)^2 instead of 0, so numpy and C give the same finite vy = 0; its std is that floor's
    twice (R at the floor, plus the gyro's own term): sqrt(2) l_r r_std."""
    n = 2000
    u = np.column_stack([np.zeros((n, 4)), np.full((n, 4), 15.0 / RACE_CAR["tire_radius"])])
    numpy_out, _ = FilterEstimator(RACE_CAR, core="rear_axle", backend="numpy").run_all(u)
    assert np.isfinite(numpy_out).all() and np.all(numpy_out[:, 1] == 0.0)
    assert numpy_out[-1, 2] == pytest.approx(math.sqrt(2.0) * RACE_CAR["lr"] * RearAxleTuning().r_std, rel=1e-12)
    if CC is not None:
        compiled_out, _ = FilterEstimator(RACE_CAR, core="rear_axle", backend="compiled").run_all(u)
        assert np.array_equal(compiled_out, numpy_out)


def test_bad_settings_and_names_are_refused():
    """Non-physical tuning values and an unknown filter: typed errors naming what is valid."""
    with pytest.raises(InvalidParameterError, match="highpass_hz"):
        RearAxleTuning(highpass_hz=-0.3)
    with pytest.raises(InvalidParameterError, match="bound"):
        RearAxleTuning(bound=0.5)
    with pytest.raises(InvalidParameterError, match="valid filters: kf, rear_axle"):
        FilterEstimator(RACE_CAR, core="ekf")
    assert PRIOR_REL_STD == pytest.approx(math.log(24 / 7) / math.sqrt(12))


def test_the_default_model_is_the_rear_axle_filter_everywhere(tmp_path):
    """``"default"`` is one name for the rear-axle filter: make_estimator, the envs and vvenv estimate give its
    numbers (bit for bit on 20 s of the real lap; the CSV with the C_r in use per sample), and asking for its
    trained file names the networks that have one."""
    import gymnasium as gym

    from vvenv import cli
    from vvenv.estimation import DEFAULT_MODEL, resolve_estimator
    from vvenv.estimation.backends import make_estimator

    assert DEFAULT_MODEL == "rear_axle"
    c = _read_piece(DEFAULT_REAL / "ferrari_250lm__lap_00.csv.gz")
    u = np.stack([c[s] for s in INPUT_SIGNALS], axis=1)[:2000]
    default, _ = make_estimator("default", RACE_CAR).run_all(u)
    rear, _ = make_estimator("rear_axle", RACE_CAR).run_all(u)
    assert np.array_equal(default, rear)
    env = gym.make("vvenv/StepSteer-v0", vehicle="e_class_sedan", estimator="default")
    env.reset(seed=0)
    assert isinstance(env.get_wrapper_attr("estimator").kf, RearAxleFilter)
    env.close()
    with pytest.raises(InvalidParameterError, match="'fnn'"):
        resolve_estimator("default")
    log = _csv(tmp_path / "lap.csv", c, 2000)
    (tmp_path / "car.json").write_text(json.dumps(RACE_CAR))
    out = tmp_path / "est.csv"
    assert cli.main(["estimate", "--in", str(log), "--vehicle", str(tmp_path / "car.json"), "--out", str(out)]) == 0
    written = np.loadtxt(out, delimiter=",", skiprows=1)
    header = "time,vx_hat,vy_hat,vy_std,c_front,c_rear,c_front_std,c_rear_std,fault"
    assert open(out).readline().strip() == header  # the C_r identified so far, sample by sample
    np.testing.assert_allclose(written[:, 2], rear[:, 1], atol=6e-6)  # 5 decimals
    np.testing.assert_allclose(written[:, 5], rear[:, 4], rtol=1e-5)


DRIVER = """#include <stdio.h>
#include "vvenv_rear_axle.h"
int main(void) {
    vvenv_ra_state state;
    double row[8];
    float in[8], out[3];
    vvenv_ra_reset(&state);
    while (fread(row, sizeof row, 1, stdin) == 1) {
        for (int i = 0; i < 8; i++) in[i] = (float)row[i];
        vvenv_ra_step(&state, in, out);
        fwrite(out, sizeof out, 1, stdout);
    }
    return 0;
}
"""


def test_vvenv_export_writes_the_default_as_float_c_that_follows_the_reference(tmp_path, capsys):
    """``vvenv export --format c`` (the default model) writes vvenv_rear_axle.h/.c for the car; they compile under
    -Wall -Wextra -Werror -pedantic -Wdouble-promotion (float maths only), and on the whole real race lap (inputs
    rounded to float32) give vx, vy, vy_std within 1e-3 m/s of the numpy reference (float32 arithmetic);
    the single-track filter is not exported and the refusal names what is."""
    import subprocess

    from vvenv import cli

    if CC is None:
        pytest.skip("no C compiler")
    (tmp_path / "car.json").write_text(json.dumps(RACE_CAR))
    out = tmp_path / "c"
    assert cli.main(["export", "--vehicle", str(tmp_path / "car.json"), "--format", "c", "--out", str(out)]) == 0
    assert "vvenv_rear_axle.c" in capsys.readouterr().out
    (out / "main.c").write_text(DRIVER)
    flags = ["-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-pedantic", "-Wdouble-promotion"]
    build = subprocess.run([CC, *flags, "-o", str(out / "t"), str(out / "main.c"), str(out / "vvenv_rear_axle.c"),
                            "-lm"], capture_output=True, text=True, timeout=120)  # fmt: skip
    assert build.returncode == 0, build.stderr
    c = _read_piece(DEFAULT_REAL / "ferrari_250lm__lap_00.csv.gz")
    u = np.stack([c[s] for s in INPUT_SIGNALS], axis=1)
    ran = subprocess.run([str(out / "t")], input=u.tobytes(), capture_output=True, timeout=120)
    exported = np.frombuffer(ran.stdout, np.float32).reshape(-1, 3)
    reference = FilterEstimator(RACE_CAR, core="rear_axle", backend="numpy").run_all(u)[0][:, :3]  # vx, vy, vy_std
    assert exported.shape == reference.shape
    assert np.abs(exported - reference).max() < 1e-3
    # 30 min of cornering with a 0.5 m/s^2 accelerometer offset: no float32 state grows with it (the high-pass of
    # the a_y integral is one biquad), so the export stays within 1e-3 m/s (measured 6e-5 over 2 h)
    t = np.arange(180_000) / 100.0
    speed, swa = 20.0 + 5.0 * np.sin(t / 60.0), 0.8 * np.sin(2 * np.pi * t / 7.0)
    r = speed * swa / RACE_CAR["steering_ratio"] / (RACE_CAR["lf"] + RACE_CAR["lr"])
    omega = np.tile(speed / RACE_CAR["tire_radius"], (4, 1))
    u = np.column_stack([np.zeros_like(t), speed * r + 0.5, r, swa, *omega])
    ran = subprocess.run([str(out / "t")], input=u.tobytes(), capture_output=True, timeout=120)
    exported = np.frombuffer(ran.stdout, np.float32).reshape(-1, 3)
    reference = FilterEstimator(RACE_CAR, core="rear_axle", backend="compiled").run_all(u)[0][:, :3]
    assert np.abs(exported - reference).max() < 1e-3
    argv = ["export", "--model", "kf", "--vehicle", str(tmp_path / "car.json"), "--format", "c", "--out", str(out)]
    assert cli.main(argv) == 2
    assert "rear-axle filter (--model default or rear_axle) and the networks" in capsys.readouterr().err


def test_vvenv_export_onnx_of_the_default_is_the_filter_step(tmp_path):
    """``vvenv export --format onnx`` (the default) writes the filter's step as an ONNX graph: run by onnxruntime
    sample by sample over the whole real race lap from the cold-start state of its metadata, it follows the numpy
    reference within 1e-3 m/s (float32; measured 2e-4); the float64 graph does the same operations: equal bits."""
    ort = pytest.importorskip("onnxruntime")
    from vvenv import cli
    from vvenv.estimation.onnx_export import rear_axle_onnx_model

    (tmp_path / "car.json").write_text(json.dumps(RACE_CAR))
    argv = ["export", "--vehicle", str(tmp_path / "car.json"), "--format", "onnx", "--out", str(tmp_path)]
    assert cli.main(argv) == 0
    c = _read_piece(DEFAULT_REAL / "ferrari_250lm__lap_00.csv.gz")
    u = np.stack([c[s] for s in INPUT_SIGNALS], axis=1)
    reference = FilterEstimator(RACE_CAR, core="rear_axle", backend="numpy").run_all(u)[0][:, :3]  # vx, vy, vy_std
    graphs = {np.float32: (tmp_path / "vvenv_rear_axle.onnx").read_bytes(),
              np.float64: rear_axle_onnx_model(RACE_CAR, "float64").SerializeToString()}  # fmt: skip
    for dtype, graph in graphs.items():
        session = ort.InferenceSession(graph, providers=["CPUExecutionProvider"])
        meta = session.get_modelmeta().custom_metadata_map
        state = np.array(json.loads(meta["start_state"]), dtype)
        rows = []
        for row in u.astype(dtype):
            state, estimate = session.run(None, {"state": state, "inputs": row})
            rows.append(estimate)
        if dtype is np.float64:
            assert np.array_equal(np.array(rows), reference)
        else:
            assert np.abs(np.array(rows) - reference).max() < 1e-3


def _csv(path, c, n=None):
    columns = ["time", *INPUT_SIGNALS]
    np.savetxt(path, np.column_stack([c[k][:n] for k in columns]), delimiter=",", header=",".join(columns),
               comments="", fmt="%.9g")  # fmt: skip
    return path


def test_vvenv_identify_rear_axle_writes_c_r_within_25_percent_and_refuses_too_little_driving(tmp_path, capsys):
    """``vvenv identify`` (its default: ``--model rear_axle``, the same file) on 10 of the real race car's laps
    (sensor columns only): C_r within 25 % of both batch fits to the truth, the linear axle's 85 kN/rad and the
    filter's own axle model's 109 (measured 99.9, std 1.9 kN/rad: the logs pooled as random effects), C_f at the prior's
    per-load ratio, and the estimator takes the file as given (over all 11, leave one out, 0.166 m/s against 0.185
    from a cold start: docs/real.md).
    15 s of one lap (12 s above v_min after the high-pass settles: under the
    30 s needed) and 60 s of straight driving with sensor noise (no cornering: without this check the noise alone
    was written as a confident C_r) are refused, naming what is missing, and nothing is written. A lap whose gyro
    lags its accelerometer by 100 ms (its own C_r 434 kN/rad, beyond the filter's bound) is named and left out:
    the file is the same as without it, and alone it is refused."""
    from vvenv import cli
    from vvenv.errors import LogError
    from vvenv.logs import LogsDisagreeWarning, identify_logs

    laps = sorted(DEFAULT_REAL.glob("*.csv.gz"))
    paths = [_csv(tmp_path / f"lap{i:02d}.csv", _read_piece(p)) for i, p in enumerate(laps)]
    (tmp_path / "car.json").write_text(json.dumps(RACE_CAR))
    params = tmp_path / "params.json"
    argv = ["identify", "--model", "rear_axle", "--in", *map(str, paths[1:]), "--vehicle", str(tmp_path / "car.json")]
    assert cli.main([*argv, "--out", str(params)]) == 0
    printed = capsys.readouterr().out
    assert "(not identified: the prior's per-load ratio to C_r)" in printed  # C_f is not
    assert f"identified from {len(paths) - 1} of {len(paths) - 1} log(s)" in printed
    found = json.loads(params.read_text())
    default = [a for a in argv if a not in ("--model", "rear_axle")]
    assert cli.main([*default, "--out", str(tmp_path / "default.json")]) == 0
    assert json.loads((tmp_path / "default.json").read_text()) == found
    late = _read_piece(laps[0])
    late["yaw_rate"] = np.r_[np.full(10, late["yaw_rate"][0]), late["yaw_rate"][:-10]]
    info: dict = {}
    with pytest.warns(LogsDisagreeWarning, match="late.csv: its own C_r is 4"):
        with_late = identify_logs([*paths[1:], _csv(tmp_path / "late.csv", late)], RACE_CAR, tmp_path / "late.json",
                                  model="rear_axle", info=info)  # fmt: skip
    assert len(info["warnings"]) == 1
    assert (info["logs"], info["logs_used"]) == (len(paths), len(paths) - 1)  # the late lap is counted, not pooled
    assert f": {len(paths) - 1} of {len(paths)} log(s), " in with_late["stiffness_source"]
    keys = ("front_axle_stiffness", "rear_axle_stiffness", "front_axle_stiffness_std", "rear_axle_stiffness_std")
    assert {k: with_late[k] for k in keys} == {k: found[k] for k in keys}
    with pytest.warns(LogsDisagreeWarning), pytest.raises(LogError, match="explains none of them"):
        identify_logs([tmp_path / "late.csv"], RACE_CAR, tmp_path / "late_alone.json", model="rear_axle")
    assert not (tmp_path / "late_alone.json").exists()
    assert found["rear_axle_stiffness"] == pytest.approx(85e3, rel=0.25)
    assert found["rear_axle_stiffness"] == pytest.approx(109e3, rel=0.25)
    assert 0 < found["rear_axle_stiffness_std"] < found["rear_axle_stiffness"]
    car = EstimatorVehicle.load(RACE_CAR)
    ratio = car.prior_stiffness[0] / car.prior_stiffness[1]
    assert found["front_axle_stiffness"] == pytest.approx(found["rear_axle_stiffness"] * ratio, rel=1e-12)
    c = _read_piece(laps[0])
    given = filter_log(EstimatorVehicle.load(found), c, core="rear_axle")["estimator"].kf
    assert 1.0 / given.car["theta0"] == found["rear_axle_stiffness"]
    short = _csv(tmp_path / "short.csv", c, 1500)
    with pytest.raises(LogError, match="above 3 m/s"):
        identify_logs([short], RACE_CAR, tmp_path / "short.json", model="rear_axle")
    assert not (tmp_path / "short.json").exists()
    # 60 s straight at 15 m/s with gyro and accelerometer noise: long enough, but no cornering to learn from
    rng = np.random.default_rng(0)
    n = 6000
    straight = {"time": np.arange(n) / 100.0, "ax": np.zeros(n), "ay": 0.05 * rng.normal(size=n),
                "yaw_rate": 0.002 * rng.normal(size=n), "steering_wheel_angle": np.zeros(n)}  # fmt: skip
    straight |= {f"omega_{w}": np.full(n, 15.0 / RACE_CAR["tire_radius"]) for w in ("fl", "fr", "rl", "rr")}
    with pytest.raises(LogError, match="0 s of cornering"):
        identify_logs([_csv(tmp_path / "straight.csv", straight)], RACE_CAR, tmp_path / "s.json", model="rear_axle")
    assert not (tmp_path / "s.json").exists()


def test_pooling_logs_gives_the_car_s_c_r_with_a_std_that_covers_it():
    """``pooled_rear_stiffness`` (DerSimonian-Laird random effects). Closed forms: one log, and logs that agree
    (heterogeneity Q = 0, so tau^2 = 0), give the information form summed with the prior; four that disagree,
    their variances 400x apart, give the estimator written out by hand (to 1e-9). Statistics: logs whose
    theta_i scatter about the car's theta by tau (10 % of the prior's theta) while each claims a variance 100x
    smaller (the information form's overcount of correlated samples): over 200 draws of 40 logs the std stays
    within 30 % of the car mean's true std tau / sqrt(40) (the tau^2 estimate's own sampling, sqrt(2 / 39) = 23 %
    relative, halves in tau), and 2 std covers the car's theta in >= 90 % of the draws (95 % expected); the
    information form's std is 10x too small and covers it in < 30 %."""
    car = EstimatorVehicle.load(VEHICLE).without_stiffness()
    c = RearAxleFilter(car).car
    theta0, p0 = c["theta0"], c["p0"]

    def evidence(theta, var):
        return (1.0 / var, theta / var)

    one = evidence(0.8 * theta0, (0.05 * theta0) ** 2)
    info = 1.0 / p0 + one[0]
    theta = (theta0 / p0 + one[1]) / info
    assert pooled_rear_stiffness(car, [one]) == pytest.approx(
        (1.0 / theta, math.sqrt(1.0 / info) / theta**2), rel=1e-12
    )
    info3 = 1.0 / p0 + 3 * one[0]
    theta3 = (theta0 / p0 + 3 * one[1]) / info3
    assert pooled_rear_stiffness(car, [one] * 3) == pytest.approx((1.0 / theta3, math.sqrt(1.0 / info3) / theta3**2))
    # logs that disagree, their variances 400x apart: DerSimonian and Laird's estimator written out by hand
    thetas = [0.9 * theta0, 1.1 * theta0, 0.7 * theta0, 1.4 * theta0]
    variances = [(f * 0.02 * theta0) ** 2 for f in (1.0, 3.0, 8.0, 20.0)]
    w = [1.0 / v for v in variances]
    fixed = sum(wi * t for wi, t in zip(w, thetas, strict=True)) / sum(w)
    q = sum(wi * (t - fixed) ** 2 for wi, t in zip(w, thetas, strict=True))
    tau2 = (q - 3) / (sum(w) - sum(wi * wi for wi in w) / sum(w))
    assert tau2 > 0  # they do disagree
    w_star = [1.0 / (v + tau2) for v in variances]
    info_dl = 1.0 / p0 + sum(w_star)
    theta_dl = (theta0 / p0 + sum(ws * t for ws, t in zip(w_star, thetas, strict=True))) / info_dl
    logs4 = [evidence(t, v) for t, v in zip(thetas, variances, strict=True)]
    expected = (1.0 / theta_dl, math.sqrt(1.0 / info_dl) / theta_dl**2)
    assert pooled_rear_stiffness(car, logs4) == pytest.approx(expected, rel=1e-9)

    rng = np.random.default_rng(0)
    tau, k, truth = 0.1 * theta0, 40, 0.8 * theta0
    stds, covered, covered_info = [], 0, 0
    for _ in range(200):
        logs = [evidence(t, (tau / 10) ** 2) for t in truth + tau * rng.normal(size=k)]
        rear, rear_std = pooled_rear_stiffness(car, logs)
        theta_std = rear_std / rear**2  # back to theta (first order, as the function converts it)
        stds.append(theta_std)
        covered += abs(1.0 / rear - truth) < 2 * theta_std
        info = 1.0 / p0 + sum(e[0] for e in logs)
        covered_info += abs(1.0 / rear - truth) < 2 * math.sqrt(1.0 / info)
    assert np.median(stds) == pytest.approx(tau / math.sqrt(k), rel=0.3)
    assert covered >= 180 and covered_info < 60

    # a log whose own C_r lies beyond every tire (the filter's bound, by more than 2 of its own std) is left out
    low, high = theta0 / c["bound"], theta0 * c["bound"]
    std = 0.01 * theta0
    beyond = [evidence(-0.5 * theta0, std**2), evidence(high + 3 * std, std**2), evidence(low - 3 * std, std**2)]
    near = [evidence(high + std, std**2), evidence(low - std, std**2), evidence(theta0, std**2)]
    assert explained_logs(car, [*beyond, *near, (0.0, 0.0)]) == [False] * 3 + [True] * 3 + [False]
    assert pooled_rear_stiffness(car, [*logs, *beyond]) == pooled_rear_stiffness(car, logs)


def test_vvenv_estimate_warns_when_the_stiffness_ends_at_its_bound(tmp_path):
    """The linear single-track model (tests/single_track.py) steered by three sines at 20 m/s for 30 s: a car whose
    C_r is 14x the prior (beyond the filter's 4x bound) ends the log at the bound and ``vvenv estimate`` warns,
    naming the fix; a car at 0.64x the prior does not (its C_r is identified within the bound)."""
    from vvenv.logs import StiffnessAtBoundWarning, estimate_log

    def delta(t):
        w = 2 * math.pi * t
        return math.radians(1.5) * (math.sin(0.2 * w) + 0.6 * math.sin(0.53 * w + 1) + 0.4 * math.sin(1.1 * w + 2))

    for stiffness, warns in (((1.2e6, 1.5e6), True), ((60e3, 70e3), False)):
        e = bicycle_episode(20.0, delta, 30.0, stiffness=stiffness)
        columns = {"time": np.arange(len(e.r)) / 100.0, "ax": e.ax, "ay": e.ay, "yaw_rate": e.r,
                   "steering_wheel_angle": e.swa}  # fmt: skip
        columns |= {f"omega_{w}": e.omega[:, i] for i, w in enumerate(("fl", "fr", "rl", "rr"))}
        log = _csv(tmp_path / f"car{int(stiffness[1])}.csv", columns)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            estimate_log(log, VEHICLE, tmp_path / "est.csv")
        bound = [w for w in caught if issubclass(w.category, StiffnessAtBoundWarning)]
        assert bool(bound) is warns, stiffness
        if warns:
            assert "vvenv identify --model rear_axle" in str(bound[0].message)
