"""``vvenv estimate``: the online estimator on .mcap and .csv logs, resampling, and clear errors on bad input."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from recorders import read_episode, record_test
from vvenv import cli
from vvenv.errors import VvenvError
from vvenv.estimation import FNN_ESTIMATOR, EstimatorArtifact, OnlineEstimator
from vvenv.estimation.vehicle_file import vehicle_params
from vvenv.logs import CSV_COLUMNS, SIGNALS, LogError, estimate_log, read_log
from vvenv.scenarios.campaigns import TestSpec

COLUMNS = list(CSV_COLUMNS)


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    out = tmp_path_factory.mktemp("rec")
    spec = TestSpec("log/dlc", "dlc", "vvenv/DoubleLaneChange-v0", "c_class_sedan", "dry", 0.0, 50.0, seed=1)
    return record_test(spec, out)["file"]


@pytest.fixture(scope="module")
def episode(recording):
    return read_episode(recording)


@pytest.fixture(scope="module")
def mcap_output(recording, tmp_path_factory):
    out = tmp_path_factory.mktemp("est") / "mcap.csv"
    rows = estimate_log(recording, "c_class_sedan", out, model="fnn")  # the reading path against OnlineEstimator
    return rows, out.read_text()


def _write_csv(path, data: dict[str, np.ndarray], extra: bool = False) -> None:
    """Full-precision CSV (repr of the floats) of ``data``; ``extra`` adds an ignored leading column."""
    names = list(data)
    with open(path, "w") as f:
        f.write(",".join((["note"] if extra else []) + names) + "\n")
        for i in range(len(data[names[0]])):
            f.write(",".join((["x"] if extra else []) + [repr(float(data[n][i])) for n in names]) + "\n")


def _columns(episode) -> dict[str, np.ndarray]:
    return {c: episode[c] for c in COLUMNS}


def _parse(text: str) -> np.ndarray:
    lines = text.strip().split("\n")
    assert lines[0] == "time,vx_hat,vy_hat,fault"
    return np.array([[float(x) for x in line.split(",")[:3]] for line in lines[1:]])


def test_mcap_estimates_equal_online_estimator(episode, mcap_output):
    """From the .mcap, the written CSV is exactly OnlineEstimator run on the episode's columns, formatted
    with 6 (time) and 5 (velocity) decimals, and the guard's fault code per row (0 on this healthy run)."""
    rows, text = mcap_output
    estimator = OnlineEstimator(EstimatorArtifact.load(FNN_ESTIMATOR), episode.vehicle)
    expected = ["time,vx_hat,vy_hat,fault"]
    for t, u in zip(episode["time"], episode.select(SIGNALS), strict=True):
        vx, vy = estimator.step(*u[:4], u[4:])
        assert estimator.fault == ""
        expected.append(f"{t:.6f},{vx:.5f},{vy:.5f},0")
    assert rows == len(episode.data) > 1000  # every sample of the 12 s run, one row each
    assert text == "\n".join(expected) + "\n"
    out = _parse(text)
    assert 12.0 < out[:, 1].mean() < 15.0  # a 50 km/h (13.9 m/s) test: the estimates are plausible


def test_csv_gives_the_same_output_as_mcap(episode, mcap_output, tmp_path):
    """The episode's columns as CSV (any column order, an extra column) give byte-identical output."""
    data = _columns(episode)
    data = {c: data[c] for c in reversed(COLUMNS)}
    _write_csv(tmp_path / "log.csv", data, extra=True)
    time, signals = read_log(tmp_path / "log.csv")
    assert np.array_equal(time, episode["time"]) and np.array_equal(signals["omega_rr"], episode["omega_rr"])
    rows = estimate_log(tmp_path / "log.csv", "c_class_sedan", tmp_path / "out.csv", model="fnn")
    assert rows == mcap_output[0]
    assert (tmp_path / "out.csv").read_text() == mcap_output[1]


def test_200hz_log_is_resampled_to_the_same_estimates(episode, mcap_output, tmp_path):
    """A 200 Hz log (the columns linearly interpolated onto a 5 ms grid) is resampled back to 100 Hz through the
    anti-alias decimation. The interpolation put images of the 100 Hz sensor noise above 50 Hz, which the filter
    removes together with the noise just below 50 Hz (its transition band), so the estimates follow the 100 Hz
    ones closely but not to the bit: within 0.03 m/s on every sample (0.021 reached, in the first second) and
    2e-3 m/s on average (the sensor noise the features see is 0.05 rad/s x 0.35 m = 0.018 m/s per wheel)."""
    t = episode["time"]
    fine = t[0] + np.arange(2 * len(t) - 1) * 0.005
    data = {"time": fine, **{c: np.interp(fine, t, episode[c]) for c in SIGNALS}}
    _write_csv(tmp_path / "log200.csv", data)
    info = {}
    rows = estimate_log(tmp_path / "log200.csv", "c_class_sedan", tmp_path / "out.csv", model="fnn", info=info)
    assert info["resampled"] and abs(info["rate_hz"] - 200.0) < 1e-6 and info["estimator_rate_hz"] == 100.0
    assert rows == mcap_output[0]
    got, ref = _parse((tmp_path / "out.csv").read_text()), _parse(mcap_output[1])
    assert np.array_equal(got[:, 0], ref[:, 0])
    err = np.abs(got[:, 1:] - ref[:, 1:])
    assert err.max() <= 0.03 and err.mean() <= 2e-3, (err.max(), err.mean())


def test_coarse_and_irregular_logs_are_refused(episode, tmp_path):
    data = _columns(episode)
    _write_csv(tmp_path / "log10.csv", {c: v[::10] for c, v in data.items()})
    with pytest.raises(LogError, match=r"10 Hz .*too coarse.*at least 20 Hz"):
        estimate_log(tmp_path / "log10.csv", "c_class_sedan", tmp_path / "out.csv")
    keep = np.r_[0:300, 330 : len(episode.data)]  # a 0.31 s gap
    _write_csv(tmp_path / "gap.csv", {c: v[keep] for c, v in data.items()})
    with pytest.raises(LogError, match=r"gap of 0.31 s between rows 300 and 301"):
        estimate_log(tmp_path / "gap.csv", "c_class_sedan", tmp_path / "out.csv")
    keep = np.r_[0:300:2, 300 : len(episode.data)]  # 50 Hz then 100 Hz
    _write_csv(tmp_path / "mixed.csv", {c: v[keep] for c, v in data.items()})
    with pytest.raises(LogError, match=r"irregular time steps \(10 to 20 ms, ratio 2"):
        estimate_log(tmp_path / "mixed.csv", "c_class_sedan", tmp_path / "out.csv")
    assert not (tmp_path / "out.csv").exists()


def test_a_gzipped_csv_log_gives_the_same_estimates_and_a_damaged_one_a_typed_error(episode, mcap_output, tmp_path):
    """The same CSV log gzipped (.csv.gz, as the real logs are shipped): the same CSV out, byte for byte; cut in
    the middle of its stream, or not gzip at all: LogError naming the file, no output written."""
    import gzip

    _write_csv(tmp_path / "log.csv", _columns(episode))
    plain, zipped = tmp_path / "plain.csv", tmp_path / "zipped.csv"
    estimate_log(tmp_path / "log.csv", episode.vehicle, plain)
    (tmp_path / "log.csv.gz").write_bytes(gzip.compress((tmp_path / "log.csv").read_bytes(), mtime=0))
    estimate_log(tmp_path / "log.csv.gz", episode.vehicle, zipped)
    assert zipped.read_bytes() == plain.read_bytes()
    data = (tmp_path / "log.csv.gz").read_bytes()
    (tmp_path / "cut.csv.gz").write_bytes(data[: len(data) // 2])
    (tmp_path / "fake.csv.gz").write_bytes(b"time,ax\n1,2\n")
    for bad in ("cut.csv.gz", "fake.csv.gz"):
        with pytest.raises(LogError, match=f"cannot read .*{bad}"):
            estimate_log(tmp_path / bad, episode.vehicle, tmp_path / "out.csv")
        assert not (tmp_path / "out.csv").exists()


def test_a_time_column_named_t_reads_as_time(episode, tmp_path):
    """The real-car logs of ../shared/real name their time column "t" (and put the steering last): such a log gives
    the same estimates, byte for byte, as the log with "time"; where a header has both, "time" is the time (a
    "t" column beside it is just another column)."""
    data = {c: v[:600] for c, v in _columns(episode).items()}
    _write_csv(tmp_path / "time.csv", data)
    order = ["t", "ax", "ay", "yaw_rate", "omega_fl", "omega_fr", "omega_rl", "omega_rr", "steering_wheel_angle"]
    _write_csv(tmp_path / "t.csv", {n: data["time" if n == "t" else n] for n in order})
    _write_csv(tmp_path / "both.csv", {**data, "t": data["time"] + 1e3})
    outs = {}
    for name in ("time", "t", "both"):
        estimate_log(tmp_path / f"{name}.csv", episode.vehicle, tmp_path / f"out_{name}.csv")
        outs[name] = (tmp_path / f"out_{name}.csv").read_bytes()
    assert outs["t"] == outs["time"] == outs["both"]


def test_bad_logs_name_the_problem(episode, tmp_path):
    data = {c: v[:200].copy() for c, v in _columns(episode).items()}
    _write_csv(tmp_path / "missing.csv", {c: v for c, v in data.items() if c not in ("ax", "omega_rl")})
    with pytest.raises(LogError, match=r"missing columns ax, omega_rl .*expected columns: time, ax, ay, yaw_rate"):
        read_log(tmp_path / "missing.csv")
    bad = dict(data, ay=data["ay"].copy())
    bad["ay"][41] = np.nan
    _write_csv(tmp_path / "nan.csv", bad)
    with pytest.raises(LogError, match=r"column 'ay', row 42 \(line 43\): NaN"):
        read_log(tmp_path / "nan.csv")
    lines = (tmp_path / "nan.csv").read_text().split("\n")
    fields = lines[5].split(",")
    fields[COLUMNS.index("yaw_rate")] = "fast"
    lines[5] = ",".join(fields)
    (tmp_path / "text.csv").write_text("\n".join(lines))
    with pytest.raises(LogError, match=r"column 'yaw_rate', row 5 \(line 6\): non-numeric value 'fast'"):
        read_log(tmp_path / "text.csv")
    back = dict(data, time=data["time"].copy())
    back["time"][100] = back["time"][99]
    _write_csv(tmp_path / "time.csv", back)
    with pytest.raises(LogError, match=r"time is not strictly increasing: row 101"):
        read_log(tmp_path / "time.csv")
    (tmp_path / "noheader.csv").write_text("\n".join(lines[1:]))
    with pytest.raises(LogError, match="header row is required"):
        read_log(tmp_path / "noheader.csv")
    with pytest.raises(LogError, match="no such file"):
        read_log(tmp_path / "absent.csv")
    with pytest.raises(LogError, match="unknown log type '.txt'"):
        read_log(tmp_path / "log.txt")


def test_hostile_csv_headers_and_outputs(episode, tmp_path):
    """Issue 20's header cases: a UTF-8 byte-order mark is stripped (the log reads as without it, bit for bit);
    a column named twice is refused, naming it; a field over the csv module's limit is a LogError, not a
    traceback; --out equal to --in is refused before anything is written, the input left as it was."""
    data = {c: v[:200].copy() for c, v in _columns(episode).items()}
    _write_csv(tmp_path / "plain.csv", data)
    text = (tmp_path / "plain.csv").read_text()
    (tmp_path / "bom.csv").write_bytes(b"\xef\xbb\xbf" + text.encode())
    t0, s0 = read_log(tmp_path / "plain.csv")
    t1, s1 = read_log(tmp_path / "bom.csv")
    assert np.array_equal(t0, t1) and all(np.array_equal(s0[c], s1[c]) for c in s0)
    header, rest = text.split("\n", 1)
    (tmp_path / "twice.csv").write_text(header.replace("time,", "ax,time,", 1) + "\n" + rest.replace("\n", "\n0,")[:-2])
    with pytest.raises(LogError, match="names ax more than once"):
        read_log(tmp_path / "twice.csv")
    (tmp_path / "huge.csv").write_text(header + "\n" + '"' + "1" * 200_000 + '"' + "\n")
    with pytest.raises(LogError, match="not a readable CSV log"):
        read_log(tmp_path / "huge.csv")
    with pytest.raises(LogError, match="would overwrite the input log"):
        estimate_log(tmp_path / "plain.csv", "c_class_sedan", tmp_path / "plain.csv")
    assert (tmp_path / "plain.csv").read_text() == text


def test_bad_vehicles_name_the_problem(tmp_path):
    assert vehicle_params("c_class_sedan") == {
        "mass": 1550.0,
        "yaw_inertia": 3119.84,
        "track_front": 1.59,
        "track_rear": 1.55,
        "tire_radius": 0.315,
        "steering_ratio": 16.0,
        "lf": 1.36,
        "lr": 1.48,
    }
    with pytest.raises(LogError, match=r"unknown vehicle 'tesla'.*c_class_sedan.*params.json") as err:
        vehicle_params("tesla")
    assert isinstance(err.value, VvenvError) and isinstance(err.value, ValueError)
    params = {**vehicle_params("c_class_sedan"), "name": "my car", "wheelbase": 2.8}
    (tmp_path / "ok.json").write_text(json.dumps(params))
    assert vehicle_params(tmp_path / "ok.json")["steering_ratio"] == 16.0  # other keys ignored
    (tmp_path / "car.json").write_text(json.dumps({k: v for k, v in params.items() if k != "mass"}))
    with pytest.raises(LogError, match=r"car.json: missing vehicle parameters mass; needed: mass \[kg\]"):
        vehicle_params(str(tmp_path / "car.json"))
    (tmp_path / "neg.json").write_text(json.dumps({**params, "tire_radius": -0.3}))
    with pytest.raises(LogError, match=r"tire_radius must be a positive finite number \[m\], got -0.3"):
        vehicle_params(tmp_path / "neg.json")
    (tmp_path / "broken.json").write_text("{mass: 1")
    with pytest.raises(LogError, match="not valid JSON"):
        vehicle_params(tmp_path / "broken.json")
    with pytest.raises(LogError, match="does not exist"):
        vehicle_params(tmp_path / "absent.json")


def test_cli_end_to_end(recording, mcap_output, episode, tmp_path, capsys):
    params = {**vehicle_params("c_class_sedan"), "name": "json car"}
    (tmp_path / "car.json").write_text(json.dumps(params))
    out = tmp_path / "sub" / "est.csv"
    argv = ["estimate", "--in", str(recording), "--vehicle", str(tmp_path / "car.json"), "--out", str(out)]
    assert cli.main([*argv, "--model", "fnn"]) == 0
    assert out.read_text() == mcap_output[1]  # a params.json with the catalog values: the same estimates
    step = "compiled" if shutil.which("cc") or shutil.which("gcc") or shutil.which("clang") else "numpy"
    assert (
        f"wrote {len(episode.data)} rows (time [s], vx_hat, vy_hat, fault; at 100 Hz; {step} step) to {out}"
        in capsys.readouterr().out
    )

    _write_csv(tmp_path / "bad.csv", {c: v[:100] for c, v in _columns(episode).items() if c != "omega_fl"})
    argv = ["estimate", "--in", str(tmp_path / "bad.csv"), "--vehicle", "c_class_sedan", "--out", str(tmp_path / "x")]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "missing columns omega_fl" in err
    assert not (tmp_path / "x").exists()
    argv = ["estimate", "--in", str(recording), "--vehicle", "c_class_sedan", "--out", str(out), "--model", "no.npz"]
    assert cli.main(argv) == 2
    assert "no.npz does not exist" in capsys.readouterr().err

    with pytest.raises(SystemExit) as exit_info:
        cli.main(["estimate", "--help"])
    assert exit_info.value.code == 0
    text = capsys.readouterr().out
    for name, (unit, _) in CSV_COLUMNS.items():
        assert f"{name} " in text and f"[{unit}]" in text
    assert "time,vx_hat,vy_hat" in text
