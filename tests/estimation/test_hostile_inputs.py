"""What a hostile or careless user gives vvenv (issue 20): absurd samples, damaged model files, interrupted
writes, logs that would be silently misread. Each case has its reference: the clean run it must come back to,
the typed error it must raise, the file that must be untouched."""

from __future__ import annotations

import json
import math
import resource
import signal
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
from toolchain import needs_cc

from recorders import read_episode
from vvenv import cli
from vvenv.errors import InvalidCommandError, InvalidParameterError, OutputError
from vvenv.estimation import FNN_ESTIMATOR, ArtifactError, OnlineEstimator, load_estimator
from vvenv.estimation.export import CompiledEstimator
from vvenv.estimation.features import INPUT_SIGNALS
from vvenv.estimation.fnn import read_npz, write_npz
from vvenv.estimation.gate import PlausibilityGate, PlausibilityLimits
from vvenv.estimation.vehicle_file import VEHICLE_PARAMS, vehicle_params
from vvenv.files import write_files
from vvenv.logs import (
    LogError,
    VehicleMismatchWarning,
    estimate_log,
    read_log_and_vehicle,
    run_estimator,
)
from vvenv.simulator.vehicles import get_vehicle

RATE = 100.0
UINT32_MAX = 4294967295.0
# An estimate is back when it is within 1e-3 m/s of the clean run: the masked sample is held, so what is left is
# the input filter's response to one held sample (2nd-order Butterworth at 10 Hz: settled within ~0.1 s; 0.5 s
# stated, 0.04 s reached).
BACK_TOL = 1e-3
BACK_S = 0.5


@pytest.fixture(scope="module")
def recording(lane_change_recording):
    return lane_change_recording


def _run(estimator, inputs) -> np.ndarray:
    return np.array([estimator.step(*row[:4], row[4:]) for row in inputs])


@pytest.fixture(scope="module")
def clean(artifact, episode):
    inputs, vehicle = episode
    return _run(OnlineEstimator(artifact, vehicle), inputs)


# (row, input, value): the cases of the issue, and a steering glitch of the size the real Ferrari log has; MID is
# the middle of the lane change (the car turning, at speed)
MID = -1
CORRUPTIONS = {
    "first_wheel_1e30": (0, 4, 1e30),
    "first_wheel_uint32_max": (0, 4, UINT32_MAX),
    "mid_ay_minus_1e30": (MID, 1, -1e30),
    "mid_wheel_1e30": (MID, 7, 1e30),
    "mid_steering_glitch_7rad": (MID, 3, None),  # + 7 rad for one sample
    "mid_yaw_rate_uint32_max": (MID, 2, UINT32_MAX),
}


def _corrupt(inputs, case) -> tuple[np.ndarray, int]:
    row, col, value = CORRUPTIONS[case]
    row = len(inputs) // 2 if row == MID else row
    bad = inputs.copy()
    bad[row, col] = inputs[row, col] + 7.0 if value is None else value
    return bad, row


def test_gate_masks_nothing_on_healthy_driving(artifact, episode, clean):
    """Healthy sensors (noise, bias, tooth spikes of paper Fig. 8) pass the gate: the estimates with the gate are
    bit for bit those without it, and nothing is counted."""
    inputs, vehicle = episode
    est = OnlineEstimator(artifact, vehicle)
    assert np.array_equal(_run(est, inputs), _run(OnlineEstimator(artifact, vehicle, gate=False), inputs))
    assert est.status["gate"] == {"masked": {}, "now": []}


@pytest.mark.parametrize("case", sorted(CORRUPTIONS))
def test_one_absurd_sample_cannot_poison_the_estimate(artifact, episode, clean, case):
    """One absurd sample: the estimates before it are the clean run's bit for bit, within 1e-3 m/s of it from 0.5 s
    after it to the end, and it is counted in the status. Without the gate the same sample moves the estimate by
    over 100 times that (the test would fail: 0.16 m/s of vy for the steering glitch, vx_hat ~ -3e13 m/s for
    the 1e30 wheels)."""
    inputs, vehicle = episode
    bad, row = _corrupt(inputs, case)
    est = OnlineEstimator(artifact, vehicle)
    got = _run(est, bad)
    assert np.array_equal(got[:row], clean[:row])
    back = row + int(BACK_S * RATE)
    assert np.abs(got[back:] - clean[back:]).max() < BACK_TOL
    assert est.status["gate"]["masked"] == {INPUT_SIGNALS[CORRUPTIONS[case][1]]: 1}
    ungated = _run(OnlineEstimator(artifact, vehicle, gate=False), bad)
    assert np.abs(ungated[row:] - clean[row:]).max() > 100 * BACK_TOL


@needs_cc
@pytest.mark.parametrize("case", sorted(CORRUPTIONS))
def test_compiled_step_masks_the_same_samples(artifact, episode, case, tmp_path):
    """The compiled C step (double) runs the same gate: equal to the numpy estimator within 1e-9 m/s on the
    corrupted log, the masked sample counted, vvenv_step's code 2 on that sample and 0 on the others."""
    inputs, vehicle = episode
    bad, row = _corrupt(inputs, case)
    numpy_est = OnlineEstimator(artifact, vehicle)
    ref = _run(numpy_est, bad)
    compiled = CompiledEstimator(artifact, vehicle, cache_dir=tmp_path)
    np.testing.assert_allclose(compiled.run(bad), ref, rtol=0, atol=1e-9)
    assert compiled.status["gate"]["masked"] == numpy_est.status["gate"]["masked"]
    compiled.reset()
    codes = []
    for u in bad[: row + 3]:
        compiled._in[:] = tuple(u)
        codes.append(compiled._step(compiled._state_p, compiled._in, compiled._out))
    assert codes[row] == 2 and set(codes[:row] + codes[row + 1 :]) == {0}


def test_a_real_level_change_is_reacquired_after_the_stated_samples():
    """The rate bound grows while a channel is masked, |u - u_last| <= step (n + 1): a steering sensor re-centred
    by J = 2 rad is masked for exactly ceil(J / step) - 1 samples (step = 2000 deg/s x 10 ms), then followed."""
    gate = PlausibilityGate(0.35, RATE)
    step = math.radians(2000.0) / RATE
    jump = 2.0
    u = np.array([0.0, 0.0, 0.0, 0.1, 50.0, 50.0, 50.0, 50.0])
    gate(u)
    shifted = u.copy()
    shifted[3] += jump
    held = 0
    for _ in range(20):
        out = gate(shifted)
        held += out[3] != shifted[3]
    assert held == math.ceil(jump / step) - 1 == int(gate.masked[3])


def test_first_sample_without_a_plausible_value_takes_the_other_wheels_mean():
    """A wheel with no plausible value yet is replaced by the mean of the plausible wheels of the same sample (the
    filter's anchor is then a speed the car drives), other channels by 0; nothing ever holds the absurd value."""
    gate = PlausibilityGate(0.35, RATE)
    u = np.array([1e30, 0.2, 0.01, 0.0, UINT32_MAX, 40.0, 41.0, 42.0])
    out = gate(u)
    np.testing.assert_array_equal(out, [0.0, 0.2, 0.01, 0.0, 41.0, 40.0, 41.0, 42.0])
    assert gate.status["now"] == ["ax", "omega_fl"]


def test_plausibility_limits_are_checked():
    """Non-physical limits are a typed error naming the field."""
    with pytest.raises(InvalidParameterError, match="wheel_speed"):
        PlausibilityLimits(wheel_speed=-1.0)
    with pytest.raises(InvalidParameterError, match="jerk"):
        PlausibilityLimits(jerk=float("nan"))


# ---------------------------------------------------------------------------------------------- damaged model files
def _damage(arrays: dict, how: str) -> dict:
    arrays = {k: v.copy() for k, v in arrays.items()}
    if how == "nan_weight":
        arrays["vx_w0"][0, 0] = np.nan
    elif how == "zero_maximum":
        arrays["vy_maxima"][3] = 0.0
    elif how == "wrong_shape_layer":
        arrays["vx_w1"] = arrays["vx_w1"][:, :-1]
    elif how == "bad_mirror_map":
        arrays["vy_mirror_perm"][0] = arrays["vy_mirror_perm"][1]
    return arrays


DAMAGES = {
    "nan_weight": "non-finite",
    "zero_maximum": "must be finite and > 0",
    "wrong_shape_layer": "layer 1",
    "bad_mirror_map": "signed permutation",
    "png_renamed_npz": "PNG image",
}


@pytest.fixture(params=sorted(DAMAGES))
def damaged(request, tmp_path):
    """(path of a damaged estimator file, the words its error must carry)."""
    path = tmp_path / f"{request.param}.npz"
    if request.param == "png_renamed_npz":
        path.write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(200))
    else:
        write_npz(path, _damage(read_npz(FNN_ESTIMATOR), request.param))
    return path, DAMAGES[request.param]


def test_every_loader_refuses_a_damaged_model_file(damaged, episode, recording, tmp_path, capsys):
    """One validation for every loader: load_estimator, the numpy estimator, the compiled step and the CLI refuse a
    damaged file with an ArtifactError naming the file and what is wrong (before: NaN rows with exit 0, a
    RuntimeWarning, a raw matmul ValueError, "allow_pickle" for a PNG); the CLI writes nothing."""
    path, words = damaged
    _, vehicle = episode
    for load in (load_estimator, lambda p: OnlineEstimator(p, vehicle), lambda p: CompiledEstimator(p, vehicle)):
        with pytest.raises(ArtifactError, match=words) as err:
            load(path)
        assert str(path) in str(err.value)
    out = tmp_path / "e.csv"
    argv = ["estimate", "--in", str(recording), "--vehicle", "pickup_truck", "--model", str(path), "--out", str(out)]
    assert cli.main(argv) == 2
    message = capsys.readouterr().err
    assert str(path) in message and words in message and "Traceback" not in message
    assert not out.exists()


# ---------------------------------------------------------------------------------------------- atomic outputs
def _limited(args: list[str], limit_bytes: int) -> subprocess.CompletedProcess:
    """``vvenv args`` in a process whose files may not grow beyond ``limit_bytes`` (RLIMIT_FSIZE; SIGXFSZ ignored so
    that the write fails with EFBIG, as on a full quota)."""

    def limit():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit_bytes, limit_bytes))

    cmd = [sys.executable, "-m", "vvenv.cli", *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=300, preexec_fn=limit)


def _leftovers(folder) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name.endswith(".tmp"))


def test_estimate_under_a_file_size_limit_leaves_the_previous_output_untouched(recording, tmp_path):
    """vvenv estimate that cannot write its whole CSV (a 20 kB file-size limit; the CSV is ~40 kB): exit 2, the
    message names the file, the previous CSV is left as it was and no partial or temporary file remains (before:
    a CSV that ended mid-row)."""
    out = tmp_path / "e.csv"
    out.write_text("previous\n")
    args = ["estimate", "--in", str(recording), "--vehicle", "pickup_truck", "--out", str(out)]
    done = _limited(args, 20_000)
    assert done.returncode == 2, done.stderr
    assert f"cannot write {out}" in done.stderr and "Traceback" not in done.stderr
    assert out.read_text() == "previous\n" and _leftovers(tmp_path) == []


def test_c_export_writes_both_files_or_neither(tmp_path):
    """vvenv export under a file-size limit between the header's size and the source's: neither file is written
    and the message names the one that failed (before: a truncated .c beside a complete .h)."""
    out = tmp_path / "c"
    argv = ["export", "--model", "fnn", "--format", "c", "--vehicle", "pickup_truck", "--out", str(out)]
    done = _limited(argv, 30_000)
    assert done.returncode == 2, done.stderr
    assert "vvenv_estimator.c" in done.stderr and "none of" in done.stderr
    assert not (out / "vvenv_estimator.h").exists() and not (out / "vvenv_estimator.c").exists()
    assert _leftovers(out) == []
    assert cli.main(argv) == 0  # without the limit: both
    assert (out / "vvenv_estimator.h").stat().st_size < 30_000 < (out / "vvenv_estimator.c").stat().st_size


def test_write_files_rolls_back_when_a_rename_fails(tmp_path):
    """All or none also when the second file cannot be placed (its name is taken by a folder): the first new
    file is removed again and OutputError names the second."""
    (tmp_path / "b.c").mkdir()
    with pytest.raises(OutputError, match="b.c"):
        write_files({tmp_path / "a.h": "header", tmp_path / "b.c": "source"})
    assert not (tmp_path / "a.h").exists() and _leftovers(tmp_path) == []


# ---------------------------------------------------------------------------------------------- resampling
def _write_csv(path, columns: dict[str, np.ndarray]) -> None:
    names = list(columns)
    rows = np.column_stack([columns[c] for c in names])
    np.savetxt(path, rows, delimiter=",", header=",".join(names), comments="", fmt="%.17g")


def test_a_vibrating_1000hz_log_is_low_passed_before_it_is_downsampled(recording, episode, tmp_path):
    """A 1000 Hz log of the lane change with a zero-mean 300 Hz +-1 rad/s vibration on every wheel speed (a
    drivetrain or tone-wheel vibration): sampled at 100 Hz it folds onto 0 Hz, a constant false wheel speed
    (sin(0.7) rad/s x R = 0.25 m/s of vx here). Decimated through the anti-alias FIR, vx_hat follows the 100 Hz
    clean log's within 0.01 m/s on average and 0.05 m/s on every sample from 1 s on (the FIR's edge transient
    before; reached: 1e-3 and 0.02); plain linear interpolation, as before, is off by over 0.1 m/s on average.
    The paper's networks' vx is compared: the filters' vx is the wheels' mean, which passes on the two one-sample
    wheel-speed spikes of this recording (at 3.2 and 8.2 s, 1.3 m/s) that the FIR's transition band softens in
    the 1000 Hz log (0.3 m/s apart there, 0.019 m/s RMS elsewhere)."""
    inputs, vehicle = episode
    time = read_episode(recording)["time"]
    fine = time[0] + np.arange(10 * (len(time) - 1) + 1) * 1e-3
    columns = {"time": fine}
    for i, name in enumerate(INPUT_SIGNALS):
        columns[name] = np.interp(fine, time, inputs[:, i])
        if name.startswith("omega"):
            columns[name] += np.sin(2 * np.pi * 300.0 * fine + 0.7)
    _write_csv(tmp_path / "log1000.csv", columns)
    _write_csv(tmp_path / "log100.csv", {"time": time, **{n: inputs[:, i] for i, n in enumerate(INPUT_SIGNALS)}})
    for name in ("log1000", "log100"):
        estimate_log(tmp_path / f"{name}.csv", vehicle, tmp_path / f"{name}_out.csv", model="fnn")
    got = np.loadtxt(tmp_path / "log1000_out.csv", delimiter=",", skiprows=1)
    ref = np.loadtxt(tmp_path / "log100_out.csv", delimiter=",", skiprows=1)
    assert np.array_equal(got[:, 0], ref[:, 0])
    error = got[:, 1] - ref[:, 1]
    assert abs(error.mean()) < 0.01 and np.abs(error[int(RATE) :]).max() < 0.05
    aliased = np.column_stack([np.interp(time, fine, columns[n]) for n in INPUT_SIGNALS])
    plain = _run(OnlineEstimator(load_estimator("fnn"), vehicle), aliased)
    assert (plain[:, 0] - ref[:, 1]).mean() > 0.1


# ---------------------------------------------------------------------------------------------- vehicles
def test_a_recording_is_estimated_with_its_own_car_and_another_given_one_is_named(recording, tmp_path, capsys):
    """Without --vehicle a recording is estimated with the car it stores (the same bytes as naming that car); with
    another car's parameters the estimate uses them, and a VehicleMismatchWarning names every parameter that
    differs (before: 15.2 m/s for 16.7 without a word). A CSV log does not name its car: --vehicle is required."""
    own, named = tmp_path / "own.csv", tmp_path / "named.csv"
    estimate_log(recording, None, own)
    estimate_log(recording, "pickup_truck", named)
    assert own.read_bytes() == named.read_bytes()
    with pytest.warns(VehicleMismatchWarning, match=r"pickup_truck.*mass .*tire_radius"):
        estimate_log(recording, "c_class_sedan", tmp_path / "other.csv")
    assert cli.main(["estimate", "--in", str(recording), "--vehicle", "c_class_sedan", "--out", str(named)]) == 0
    assert "warning:" in capsys.readouterr().err
    _write_csv(tmp_path / "log.csv", {"time": np.arange(3) / RATE, **{n: np.ones(3) for n in INPUT_SIGNALS}})
    with pytest.raises(LogError, match="give --vehicle"):
        estimate_log(tmp_path / "log.csv", None, tmp_path / "x.csv")


@pytest.mark.parametrize(
    ("key", "value", "words"),
    [
        ("tire_radius", 31, r"tire_radius = 31 m is outside the range of road vehicles, 0.1 to 1 m"),
        ("mass", 1.8, r"mass = 1.8 kg is outside"),  # tonnes
        ("track_front", 1600, r"track_front = 1600 m is outside"),  # millimetres
        ("rear_axle_stiffness", 1e12, r"rear_axle_stiffness = 1e\+12 N/rad is outside"),
        ("yaw_inertia", 10**400, r"yaw_inertia must be a positive finite number \[kg m\^2\], got 1000000000"),
    ],
)
def test_vehicle_parameters_out_of_the_range_of_road_vehicles_are_refused(key, value, words, tmp_path):
    """A parameter in another unit (a radius in cm gave vx_hat 1999 m/s) or too large for a float (a 400-digit
    integer was an OverflowError traceback) is a LogError naming the key, its unit and the range."""
    params = {**get_vehicle("pickup_truck").to_dict(), key: value}
    path = tmp_path / "car.json"
    path.write_text(json.dumps({k: params[k] for k in (*VEHICLE_PARAMS, key)}))
    with pytest.raises(LogError, match=words):
        vehicle_params(path)
    with pytest.raises(LogError, match="not valid JSON"):  # an integer beyond Python's 4300-digit limit
        path.write_text('{"mass": ' + "9" * 5000 + "}")
        vehicle_params(path)


def test_env_parameters_and_actions_of_the_wrong_type_are_typed_errors():
    """speed_kph='60', a string or a dict as an action: InvalidParameterError / InvalidCommandError (vvenv's typed
    errors, also ValueErrors) naming what was given, not a bare TypeError from deep inside."""
    with pytest.raises(InvalidParameterError, match="speed_kph must be a number, got str '60'"):
        gym.make("vvenv/DoubleLaneChange-v0", speed_kph="60")
    env = gym.make("vvenv/DoubleLaneChange-v0")
    env.reset(seed=0)
    for action in ("abc", {"steer": 0.1}, [0.1, "a"]):
        with pytest.raises(InvalidCommandError, match="action must be 2 numbers"):
            env.step(action)
    env.close()


# ---------------------------------------------------------------------------------------------- long logs
@needs_cc
def test_estimate_runs_the_compiled_step_equal_to_numpy(artifact, recording):
    """vvenv estimate's default backend is the compiled C step (the whole log in a few C calls): its estimates equal
    the numpy estimator's within 1e-9 m/s (3.6e-15 reached in test_export), what the gate masked the same."""
    time, signals, vehicle = read_log_and_vehicle(recording)
    signals = dict(signals)
    signals["omega_fl"] = signals["omega_fl"].copy()
    signals["omega_fl"][10] = UINT32_MAX
    params = vehicle_params(vehicle)
    compiled, masked_c, used_c, fault_c = run_estimator(artifact, params, signals, "auto")
    numpy_out, masked_n, used_n, fault_n = run_estimator(artifact, params, signals, "numpy")
    assert (used_c, used_n) == ("compiled", "numpy") and masked_c == masked_n == {"omega_fl": 1}
    np.testing.assert_allclose(compiled, numpy_out, rtol=0, atol=1e-9)
    assert np.array_equal(fault_c, fault_n) and fault_c[10] == 1  # the guard's codes: the gate's mask is 1


def test_an_estimator_file_that_unpacks_to_hundreds_of_megabytes_is_refused_unread(tmp_path):
    """A small .npz whose member unpacks to 300 MiB of zeros (a zip bomb; the 1 GiB of the hostile-input review
    costs too long to write in a test): refused from the zip directory with ArtifactError naming the member, in a
    fresh process whose peak memory stays below 300 MiB (its imports take ~40 MiB; reading the member would take
    300 MiB more). Linux (/proc)."""
    import zipfile

    path = tmp_path / "bomb.npz"
    header = np.lib.format.header_data_from_array_1_0(np.zeros(1))
    header["shape"] = (300 * 2**20 // 8,)
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as z, z.open("w.npy", "w", force_zip64=True) as f:
        np.lib.format.write_array_header_1_0(f, header)
        block = bytes(2**20)
        for _ in range(300):
            f.write(block)
    assert path.stat().st_size < 2 * 2**20
    with pytest.raises(ArtifactError, match="w.npy unpacks to"):
        read_npz(path)
    # the child's own peak: VmHWM of its memory map (ru_maxrss would carry the forking test process's peak over)
    child = (
        "import sys\n"
        "from vvenv.estimation.fnn import ArtifactError, read_npz\n"
        "try:\n    read_npz(sys.argv[1])\nexcept ArtifactError:\n    pass\n"
        "print(next(l.split()[1] for l in open('/proc/self/status') if l.startswith('VmHWM')))"
    )
    done = subprocess.run([sys.executable, "-c", child, str(path)], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert int(done.stdout.split()[-1]) * 1024 < 300 * 2**20  # [kB]


def test_a_killed_writer_leaves_no_temporary_file_behind_the_next_write(tmp_path):
    """A writer killed mid-write leaves its hidden ``.NAME.PID.tmp``; the next write of NAME removes it (its
    process is gone) and keeps a live process's one (a concurrent writer)."""
    import os

    from vvenv.files import write_atomic

    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    stale = tmp_path / f".out.csv.{int(dead.stdout)}.tmp"
    stale.write_text("half a file")
    live = tmp_path / f".out.csv.{os.getppid()}.tmp"
    live.write_text("another writer's")
    write_atomic(tmp_path / "out.csv", "a,b\n")
    assert not stale.exists() and live.exists() and (tmp_path / "out.csv").read_text() == "a,b\n"
