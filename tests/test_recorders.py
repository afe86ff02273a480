"""MCAP recorders, reader and dataset builder (``recorders``).

References: what the env produced, sample for sample (exact, float32 -> float64 casts are exact); a second,
independent recording (sha256 of the bytes); the documented contracts of ``recorders`` (a ``*.mcap`` name only
ever holds a finished file, resume keeps complete files and redoes the rest, bad files raise
``CorruptRecordingError`` naming the file, write errors raise ``RecordingError`` naming the file).

Permission tests (chmod) do not work when the tests run as root, so write errors are provoked by a path whose
parent is a regular file (NotADirectoryError) and by a real OS file-size limit (RLIMIT_FSIZE: writes beyond it
fail with EFBIG, as writes to a full disk fail with ENOSPC).
"""

from __future__ import annotations

import hashlib
import io
import json
import re
import signal
import subprocess
import sys
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pytest
import zstandard
from mcap.reader import make_reader

from recorders import (
    CorruptRecordingError,
    EpisodeRecorder,
    MixedRecordingModeError,
    RecordEpisodes,
    RecordingError,
    build_dataset,
    episode_path,
    load_dataset,
    mcap_io,
    read_episode,
    record_test,
    recording_files,
    stack,
    validate_file,
)
from recorders.dataset import _windowed
from recorders.mcap_io import pack_signals, unpack_signals
from recorders.mcap_writer import ChunkedWriter
from recorders.signals import columns as signal_columns
from vvenv.cli import main
from vvenv.scenarios.campaigns import TestSpec
from vvenv.simulator.sensors import SensorConfig
from vvenv.simulator.surfaces import SURFACES
from vvenv.simulator.vehicles import get_vehicle

STEP_NS = 10_000_000  # 100 Hz sample rate, in ns
JSON_TOPICS = ("/imu", "/wheels", "/steering", "/road", "/truth")
PER_STEP_TOPICS = ("/tf", *JSON_TOPICS)  # one message each per sample; /scene once
WHEELS = ("fl", "fr", "rl", "rr")

# Observation key -> the recorded columns it fills (written out here, not taken from recorders.signals).
OBS_COLUMNS = (
    ("acceleration", ("ax", "ay", "az")),
    ("angular_rate", ("roll_rate", "pitch_rate", "yaw_rate")),
    ("wheel_speed", tuple(f"omega_{w}" for w in WHEELS)),
    ("steering_wheel_angle", ("steering_wheel_angle",)),
    ("drive_torque", tuple(f"drive_torque_{w}" for w in WHEELS)),
    ("brake_torque", tuple(f"brake_torque_{w}" for w in WHEELS)),
    ("position", ("gnss_x", "gnss_y")),
    ("heading", ("gnss_heading",)),
)


def short_spec(test_id, env_id="vvenv/StepSteer-v0", steps=60, speed=60.0, seed=1, vehicle="e_class_sedan", **kw):
    """A campaign test cut to ``steps`` steps by the env's TimeLimit (``steps=None``: the whole manoeuvre)."""
    env_kwargs = () if steps is None else (("max_episode_steps", steps),)
    return TestSpec(test_id, "recorders", env_id, vehicle, "dry", 0.0, speed, seed, env_kwargs=env_kwargs, **kw)


def sha256(path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def snapshot(folder) -> dict:
    """{relative path: (sha256, size, mtime_ns)} of every .mcap under ``folder``."""
    return {
        str(p.relative_to(folder)): (sha256(p), p.stat().st_size, p.stat().st_mtime_ns) for p in recording_files(folder)
    }


def tmp_files(folder) -> list[Path]:
    return sorted(Path(folder).rglob("*.tmp"))


def drive(env, seed):
    """Reset with ``seed`` and drive one episode with the env's scripted driver; every (obs, action, reward,
    info) the env produced, the reset sample first (action None, reward 0)."""
    obs, info = env.reset(seed=seed)
    driver = env.unwrapped.make_driver()
    driver.reset(obs, info)
    dt = env.unwrapped._sim.config.sample_dt
    samples = [(obs, None, 0.0, info)]
    while True:
        action = driver(obs, info, dt)
        obs, reward, terminated, truncated, info = env.step(action)
        samples.append((obs, action, reward, info))
        if terminated or truncated:
            return samples


def expected_columns(samples, action_size: int = 2) -> dict[str, np.ndarray]:
    """Every recorded column, rebuilt from the env's own outputs."""
    cols: dict[str, list[float]] = {}

    def put(name, value):
        cols.setdefault(name, []).append(value)

    for obs, action, reward, info in samples:
        t = info["truth"]
        put("time", info["time"])
        for key, names in OBS_COLUMNS:
            values = np.asarray(obs[key], dtype=np.float64)
            assert obs[key].dtype == np.float32 and values.shape == (len(names),)
            for name, v in zip(names, values, strict=True):
                put(name, v)
        a = np.zeros(action_size) if action is None else np.asarray(action, dtype=np.float64)
        for i in range(action_size):
            put(f"action_{i}", a[i])
        put("reward", reward)
        for key in ("progress", "lateral_error", "target_speed"):
            put(key, info[key])
        for name in ("vx", "vy", "vz", "roll", "pitch", "yaw", "sideslip"):
            put(name, getattr(t, name))
        put("yaw_rate_true", t.yaw_rate)
        put("roll_rate_true", t.angular_velocity[0])
        put("pitch_rate_true", t.angular_velocity[1])
        for name, v in zip(("x", "y", "z"), t.position, strict=True):
            put(name, v)
        put("road_wheel_angle_fl", t.road_wheel_angle[0])
        put("road_wheel_angle_fr", t.road_wheel_angle[1])
        for k, w in enumerate(WHEELS):
            put(f"slip_ratio_{w}", t.slip_ratio[k])
            put(f"slip_angle_{w}", t.slip_angle[k])
            put(f"normal_load_{w}", t.normal_load[k])
            put(f"fx_{w}", t.fx[k])
            put(f"fy_{w}", t.fy[k])
            put(f"wheel_speed_true_{w}", t.wheel_speed[k])
            put(f"rolling_radius_{w}", t.rolling_radius[k])
            put(f"mu_{w}", SURFACES[t.surface[k]].mu if t.surface[k] else 0.0)
            put(f"grade_{w}", t.grade[k])
    return {k: np.array(v, dtype=np.float64) for k, v in cols.items()}


def json_normal(value):
    """``value`` as it comes back from JSON (tuples become lists)."""
    return json.loads(json.dumps(value))


# ----------------------------------------------------------------------------------------------- 1. round trip
STEP_ENV = TestSpec("rt/step", "rt", "vvenv/StepSteer-v0", "e_class_sedan", "dry", 0.0, 60.0, 0)
PARK_ENV = TestSpec("rt/park", "rt", "vvenv/ParkingSteer-v0", "c_class_sedan", "wet", 0.0, 5.0, 0)
MANEUVERS = {"vvenv/StepSteer-v0": "step_steer", "vvenv/ParkingSteer-v0": "parking_steer"}


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """Three episodes recorded by RecordEpisodes into one folder (two of a step steer, one of a parking steer),
    with everything the envs produced: {file name: (samples, env facts)}."""
    folder = tmp_path_factory.mktemp("rt")
    runs = {}
    for spec, prefix, seeds, steps in ((STEP_ENV, "step", (3, 4), 60), (PARK_ENV, "park", (5,), 45)):
        env = RecordEpisodes(spec.make_env(max_episode_steps=steps), folder, prefix=prefix, metadata={"tag": prefix})
        for episode, seed in enumerate(seeds):
            samples = drive(env, seed)
            inner = env.unwrapped
            facts = {
                "spec": spec,
                "seed": seed,
                "episode": episode,
                "steps": steps,
                "vehicle": inner.vehicle.to_dict(),
                "sensors": asdict(inner.sensor_config),
            }
            runs[f"{prefix}_{episode:05d}.mcap"] = (samples, facts)
        env.close()
    return folder, runs


def test_round_trip_sample_for_sample(recorded):
    folder, runs = recorded
    assert sorted(p.name for p in folder.iterdir()) == sorted(runs)  # finished files only, no .tmp left
    for name, (samples, facts) in runs.items():
        ep = read_episode(folder / name)
        assert len(samples) == facts["steps"] + 1  # TimeLimit cut: steps, plus the reset sample
        assert ep.data.shape == (len(samples), len(ep.columns)) and ep.data.dtype == np.float64
        assert ep.columns == tuple(c for c, _ in signal_columns(2))
        assert ep.units == tuple(u for _, u in signal_columns(2))
        expected = expected_columns(samples)
        assert set(expected) == set(ep.columns)  # every recorded column is checked below
        for column, values in expected.items():
            assert np.array_equal(ep[column], values, equal_nan=True), f"{name}: column {column}"
        assert ep["time"][0] == 0.0 and np.array_equal(ep["action_0"][:1], [0.0])

        spec = facts["spec"]
        assert (
            ep.metadata.items()
            >= {
                "env_id": spec.env_id,
                "maneuver": MANEUVERS[spec.env_id],
                "vehicle": spec.vehicle,
                "surface": spec.surface,
                "grade": 0.0,
                "speed_kph": spec.speed_kph,
                "initial_speed_kph": None,
                "action_mode": "normalized",
                "tag": name.split("_")[0],
                "seed": facts["seed"],
                "episode": facts["episode"],
                "status": "complete",
                "samples": len(samples),
            }.items()
        )
        assert ep.vehicle == json_normal(facts["vehicle"]) == json_normal(get_vehicle(spec.vehicle).to_dict())
        assert ep.sensors == json_normal(facts["sensors"]) == json_normal(asdict(SensorConfig()))
        assert validate_file(folder / name) == 1 + len(PER_STEP_TOPICS) * len(samples)


def test_to_dataframe_names_columns_with_units(recorded):
    pytest.importorskip("pandas")
    folder, runs = recorded
    ep = read_episode(folder / "step_00000.mcap")
    df = ep.to_dataframe()
    assert list(df.columns) == [f"{c} [{u}]" for c, u in signal_columns(2)]
    assert df.columns[0] == "time [s]" and "vx [m/s]" in df.columns and "normal_load_fl [N]" in df.columns
    assert np.array_equal(df.to_numpy(), ep.data, equal_nan=True)
    samples = runs["step_00000.mcap"][0]
    assert np.array_equal(df["vx [m/s]"].to_numpy(), [info["truth"].vx for *_, info in samples])


def test_load_dataset_selects_by_metadata_and_stack_concatenates(recorded):
    folder, runs = recorded
    names = lambda episodes: [e.path.name for e in episodes]  # noqa: E731
    assert names(load_dataset(folder)) == ["park_00000.mcap", "step_00000.mcap", "step_00001.mcap"]
    assert names(load_dataset(folder, where={"tag": "step"})) == ["step_00000.mcap", "step_00001.mcap"]
    assert names(load_dataset(folder, where={"tag": "step", "episode": 1})) == ["step_00001.mcap"]
    assert names(load_dataset(folder, where={"seed": [5, 99]})) == ["park_00000.mcap"]  # list: any of them
    assert names(load_dataset(folder, where={"surface": ("wet",)})) == ["park_00000.mcap"]
    assert names(load_dataset(folder, where=lambda m: m["seed"] >= 4)) == ["park_00000.mcap", "step_00001.mcap"]
    assert load_dataset(folder, where={"tag": "none"}) == []

    steps = load_dataset(folder, where={"tag": "step"})
    stacked = stack(steps, ["time", "vx", "action_1"])
    reference = [
        (info["time"], info["truth"].vx, 0.0 if action is None else float(action[1]))
        for name in ("step_00000.mcap", "step_00001.mcap")
        for _obs, action, _reward, info in runs[name][0]
    ]
    assert np.array_equal(stacked, np.array(reference))
    assert stack([], ["time", "vx"]).shape == (0, 2)


def test_record_episodes_keeps_unfinished_episodes_out_of_the_final_name(tmp_path):
    """An episode ended by a reset or close before it ended is finished as "interrupted" under *.mcap.tmp."""
    env = RecordEpisodes(STEP_ENV.make_env(), tmp_path, prefix="cut")
    obs, info = env.reset(seed=1)
    for _ in range(20):
        env.step(np.zeros(2, np.float32))
    env.reset(seed=2)
    for _ in range(10):
        env.step(np.zeros(2, np.float32))
    env.close()
    assert recording_files(tmp_path) == []
    first, second = tmp_path / "cut_00000.mcap.tmp", tmp_path / "cut_00001.mcap.tmp"
    assert tmp_files(tmp_path) == [first, second]
    a, b = read_episode(first), read_episode(second)
    assert (a.metadata["status"], len(a.data)) == ("interrupted: reset before the episode ended", 21)
    assert (b.metadata["status"], len(b.data)) == ("interrupted: env closed before the episode ended", 11)
    with pytest.raises(CorruptRecordingError, match="status") as err:
        validate_file(first)
    assert err.value.path == first and str(first) in str(err.value)


# ---------------------------------------------------------------------------------------------- 2. determinism
def test_same_test_gives_the_same_bytes_and_sim_time_log_times(tmp_path):
    spec = short_spec("det/t1", steps=80, seed=11)
    a, b = record_test(spec, tmp_path / "a"), record_test(spec, tmp_path / "b")
    fa, fb = Path(a["file"]), Path(b["file"])
    assert fa == episode_path(tmp_path / "a", spec) and fa.name == "t1.mcap"
    assert sha256(fa) == sha256(fb)
    assert {**a, "file": None} == {**b, "file": None}
    other = record_test(short_spec("det/t1", steps=80, seed=12), tmp_path / "c")  # the seed matters
    assert sha256(other["file"]) != sha256(fa)

    ep = read_episode(fa)
    n = len(ep.data)
    assert n == 81 == a["samples"]
    times: dict[str, list[tuple[int, int]]] = {}
    truth_json = []
    with open(fa, "rb") as f:
        messages = list(make_reader(f).iter_messages())
    assert messages[0][2].log_time == 0
    for _schema, channel, message in messages:
        times.setdefault(channel.topic, []).append((message.log_time, message.publish_time))
        if channel.topic == "/truth":
            truth_json.append(json.loads(message.data))
    assert times["/scene"] == [(0, 0)]
    ticks = [(k * STEP_NS, k * STEP_NS) for k in range(n)]
    for topic in PER_STEP_TOPICS:
        assert times[topic] == ticks, topic
    assert np.array_equal(np.round(ep["time"] * 1e9).astype(np.int64), [t for t, _ in ticks])
    # the JSON channels carry the same values, to 6 significant digits
    assert [m["vx"] for m in truth_json] == [float(f"{v:.6g}") for v in ep["vx"]]
    assert [m["normal_load"][2] for m in truth_json] == [float(f"{v:.6g}") for v in ep["normal_load_rl"]]


class _BothWriters:
    """The recorder's writer calls, made on our ``ChunkedWriter`` and on mcap's own ``Writer`` side by side."""

    def __init__(self, stream, chunk_size):
        from mcap.writer import CompressionType, Writer

        self.ours, self.theirs = io.BytesIO(), io.BytesIO()
        self.stream = stream  # the recorder's file: gets our bytes at finish
        self.writers = (
            ChunkedWriter(self.ours, chunk_size=chunk_size),
            Writer(self.theirs, chunk_size=chunk_size, compression=CompressionType.ZSTD, enable_data_crcs=True),
        )
        _BothWriters.made.append(self)

    def __getattr__(self, name):
        def both(*args, **kwargs):
            results = [getattr(w, name)(*args, **kwargs) for w in self.writers]
            assert results[0] == results[1], name  # the same schema and channel ids
            if name == "finish":
                self.stream.write(self.ours.getvalue())
            return results[0]

        return both


@pytest.mark.parametrize("chunk_size", [1024 * 1024, 4096])
def test_chunked_writer_writes_the_bytes_of_mcaps_writer(tmp_path, monkeypatch, chunk_size):
    """Reference: mcap's own ``Writer`` with the same calls, byte for byte (one chunk, and many: 4 KiB chunks
    cut an 80-step episode into 19, with the attachment written while a chunk is open); the file reads back."""
    _BothWriters.made = []
    monkeypatch.setattr(mcap_io, "ChunkedWriter", lambda stream: _BothWriters(stream, chunk_size))
    entry = record_test(short_spec("writer/t1", steps=80, seed=5), tmp_path)
    (both,) = _BothWriters.made
    assert both.ours.getvalue() == both.theirs.getvalue()
    with open(entry["file"], "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary.statistics.message_count == 1 + 81 * len(PER_STEP_TOPICS)
        assert (summary.statistics.chunk_count > 10) == (chunk_size == 4096)
        assert len(list(reader.iter_messages())) == summary.statistics.message_count
    assert validate_file(entry["file"]) == summary.statistics.message_count  # every CRC checked


# ------------------------------------------------------------------------------------------ 3. dataset builder
DATASET = [
    short_spec("ds/step_suv", steps=70, seed=1, vehicle="e_class_suv"),
    short_spec("ds/step_sedan", steps=50, seed=2, vehicle="c_class_sedan", speed=80.0),
    short_spec("ds/park_escalade", env_id="vvenv/ParkingSteer-v0", steps=None, speed=0.0, seed=3, vehicle="escalade"),
    short_spec("top_level", env_id="vvenv/ParkingSteer-v0", steps=40, speed=5.0, seed=4),
]


def check_manifest(out, manifest, specs):
    assert json.loads((out / "manifest.json").read_text()) == manifest
    entries = manifest["episodes"]
    assert [e["test_id"] for e in entries] == [s.test_id for s in specs]
    for entry, spec in zip(entries, specs, strict=True):
        path = episode_path(out, spec)
        ep = read_episode(path)
        assert entry["file"] == str(path)
        assert entry["samples"] == ep.metadata["samples"] == len(ep.data)
        assert entry["bytes"] == path.stat().st_size
        assert entry["vehicle"] == spec.vehicle_name == ep.metadata["vehicle"]
        assert entry["completed"] == ep.metadata["completed"]
        assert entry["duration_s"] == ep.metadata["duration_s"] == ep["time"][-1]
    totals = manifest["totals"]
    assert totals["episodes"] == len(specs) and totals["failed"] == 0 and manifest["failures"] == []
    assert totals["samples"] == sum(e["samples"] for e in entries)
    assert totals["bytes"] == sum(e["bytes"] for e in entries)
    assert totals["vehicles"] == sorted({s.vehicle_name for s in specs})


def test_build_dataset_writes_manifest_and_resumes(tmp_path):
    out = tmp_path / "out"
    first = build_dataset(DATASET, out, workers=2, progress=False, campaign="mini")
    files = [episode_path(out, s) for s in DATASET]
    assert recording_files(out) == sorted(files) and tmp_files(out) == []
    check_manifest(out, first, DATASET)
    assert first["campaign"] == "mini"
    assert (first["totals"]["recorded_now"], first["totals"]["skipped_complete"]) == (4, 0)
    # the full parking steer completes its course; the others are cut by the TimeLimit
    assert [e["completed"] for e in first["episodes"]] == [False, False, True, False]
    assert [e["samples"] for e in first["episodes"]][:2] == [71, 51]
    before = snapshot(out)

    second = build_dataset(DATASET, out, workers=2, progress=False, campaign="mini")
    assert (second["totals"]["recorded_now"], second["totals"]["skipped_complete"]) == (0, 4)
    assert snapshot(out) == before  # same bytes, not rewritten (same mtime)
    assert second["episodes"] == first["episodes"]
    check_manifest(out, second, DATASET)

    files[0].unlink()
    with open(files[1], "r+b") as f:
        f.truncate(files[1].stat().st_size // 2)
    stale = [out / "ds" / "step_suv.mcap.tmp", out / "old.mcap.tmp", out / "deep" / "er" / "x.mcap.tmp"]
    for p in stale:
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_bytes(b"partial")
    third = build_dataset(DATASET, out, workers=2, progress=False, campaign="mini")
    assert (third["totals"]["recorded_now"], third["totals"]["skipped_complete"]) == (2, 2)
    assert tmp_files(out) == []  # stale partial files removed
    after = snapshot(out)
    assert after == {**before, **{k: after[k] for k in ("ds/step_suv.mcap", "ds/step_sedan.mcap")}}
    redone = {k: before[k][:2] for k in ("ds/step_suv.mcap", "ds/step_sedan.mcap")}
    assert {k: after[k][:2] for k in redone} == redone  # recorded again: the same bytes as the first time
    assert third["episodes"] == first["episodes"]
    check_manifest(out, third, DATASET)


def test_build_dataset_from_a_generator_equals_the_list_and_resumes(tmp_path):
    """A campaign given as a generator (``vvenv record --campaign fleet --cars N``) gives the files and manifest
    of the same tests given as a list, consumed once; a second run over a new generator skips them all."""
    pulled = []

    def stream():
        for spec in DATASET:
            pulled.append(spec.test_id)
            yield spec

    listed = build_dataset(DATASET, tmp_path / "list", workers=2, progress=False)
    streamed = build_dataset(stream(), tmp_path / "stream", workers=2, progress=False, total=len(DATASET))
    assert pulled == [s.test_id for s in DATASET]
    for spec in DATASET:
        assert sha256(episode_path(tmp_path / "list", spec)) == sha256(episode_path(tmp_path / "stream", spec))
    strip = lambda m: [{**e, "file": Path(e["file"]).name} for e in m["episodes"]]  # noqa: E731
    assert strip(streamed) == strip(listed)
    assert {**streamed["totals"], "wall_s": 0} == {**listed["totals"], "wall_s": 0}
    again = build_dataset(iter(DATASET), tmp_path / "stream", workers=2, progress=False)
    assert (again["totals"]["recorded_now"], again["totals"]["skipped_complete"]) == (0, len(DATASET))
    check_manifest(tmp_path / "stream", again, DATASET)


def test_cars_sizes_only_the_fleet_campaign(tmp_path, capsys):
    assert main(["record", "--campaign", "table2", "--cars", "3", "--out", str(tmp_path / "x")]) == 2
    assert "--cars sizes the fleet campaign only" in capsys.readouterr().err
    assert main(["record", "--campaign", "fleet", "--cars", "0", "--out", str(tmp_path / "y")]) == 2
    assert "number of cars must be an integer >= 1" in capsys.readouterr().err
    assert recording_files(tmp_path) == []


# ------------------------------------------------------------------------- 4. signal byte planes, compact files
def test_pack_signals_is_lossless_and_lays_out_byte_planes():
    """Reference: the bytes of every float64 value (NaN payloads, -0.0, inf, subnormals included) and the
    documented layout, planes[c, k, t] = byte k (little-endian) of column c at sample t."""
    rng = np.random.default_rng(0)
    data = rng.normal(size=(37, 5)) * 10.0 ** rng.integers(-300, 300, size=(37, 5))
    data[0] = [np.nan, -0.0, np.inf, -np.inf, 5e-324]
    data[1, 0] = np.frombuffer(b"\x01\x00\x00\x00\x00\x00\xf8\x7f", "<f8")[0]  # a NaN with a payload
    for array in (data, data[:0], data[:1, :1]):
        packed = pack_signals(array)
        assert unpack_signals(packed).tobytes() == array.tobytes() and unpack_signals(packed).shape == array.shape
    planes = np.load(io.BytesIO(zstandard.ZstdDecompressor().decompress(pack_signals(data))))
    assert planes.dtype == np.uint8 and planes.shape == (5, 8, 37)
    for t, c in ((0, 0), (1, 0), (36, 4), (17, 2)):
        assert planes[c, :, t].tobytes() == data[t, c].astype("<f8").tobytes()
    with pytest.raises(ValueError, match="byte planes"):
        unpack_signals(zstandard.ZstdCompressor().compress(npy_bytes(data)))  # a float64 .npy is not planes


def npy_bytes(array) -> bytes:
    buffer = io.BytesIO()
    np.save(buffer, array, allow_pickle=False)
    return buffer.getvalue()


def mcap_records(path) -> dict:
    """The attachments {name: bytes}, metadata {name: dict}, message counts per topic and channels of a file."""
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        counts: dict[str, int] = {}
        for _schema, channel, _message in reader.iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
        return {
            "attachments": {a.name: a.data for a in reader.iter_attachments()},
            "metadata": {m.name: dict(m.metadata) for m in reader.iter_metadata()},
            "counts": counts,
            "channels": sorted(c.topic for c in reader.get_summary().channels.values()),
        }


COMPACT_OVERHEAD_BYTES = 1024  # MCAP framing of a compact file: magic, header, record headers, summary (985 here)


def test_compact_file_loads_the_same_arrays_with_only_the_attachment_and_metadata(tmp_path):
    """The same test recorded with and without ``compact``: bitwise equal arrays and equal records; the compact
    file has no channels, and its size is bounded by what it keeps (the attachment and metadata payloads)."""
    spec = short_spec("cmp/t1", steps=120, seed=7)
    full = Path(record_test(spec, tmp_path / "full")["file"])
    entry = record_test(spec, tmp_path / "compact", compact=True)
    compact = Path(entry["file"])
    a, b = read_episode(full), read_episode(compact)
    assert (a.compact, b.compact, entry["compact"]) == (False, True, True)
    assert b.data.dtype == a.data.dtype == np.float64 and b.data.shape == a.data.shape == (121, len(a.columns))
    assert b.data.tobytes() == a.data.tobytes()
    records = lambda e: (e.columns, e.units, e.metadata, e.vehicle, e.sensors)  # noqa: E731
    assert records(b) == records(a)
    assert validate_file(compact) == 0 and validate_file(full) == 1 + len(PER_STEP_TOPICS) * 121

    kept, viewed = mcap_records(compact), mcap_records(full)
    assert kept["channels"] == [] and kept["counts"] == {}
    assert viewed["channels"] == sorted(("/scene", *PER_STEP_TOPICS))
    assert kept["attachments"] == viewed["attachments"]  # the same bytes: one encoding for both
    assert list(kept["attachments"]) == ["signals.planes.npy.zst"]
    assert kept["metadata"]["vvenv"]["compact"] == "true" and viewed["metadata"]["vvenv"]["compact"] == "false"
    assert {k: v for k, v in kept["metadata"].items() if k != "vvenv"} == {
        k: v for k, v in viewed["metadata"].items() if k != "vvenv"
    }
    payload = sum(len(v) for v in kept["attachments"].values()) + sum(
        len(k) + len(v) for m in kept["metadata"].values() for k, v in m.items()
    )
    assert payload < compact.stat().st_size <= payload + COMPACT_OVERHEAD_BYTES
    assert full.stat().st_size > compact.stat().st_size + 121 * 16 * len(PER_STEP_TOPICS)  # message indexes alone
    again = record_test(spec, tmp_path / "again", compact=True)  # reproducible: the same bytes
    assert sha256(again["file"]) == sha256(compact)


def test_files_with_the_legacy_float64_attachment_still_load(tmp_path):
    """A file as written before the byte planes (``signals.npy.zst``: the float64 .npy, zstd) loads to the same
    arrays: the records of a recording copied with that attachment in place of the planes."""
    from mcap.writer import Writer

    source = Path(record_test(short_spec("legacy/t1", steps=30, seed=3), tmp_path, compact=True)["file"])
    ep, records = read_episode(source), mcap_records(source)
    legacy = tmp_path / "legacy.mcap"
    with open(legacy, "wb") as f:
        writer = Writer(f, enable_data_crcs=True)
        writer.start(profile="", library="vvenv")
        packed = zstandard.ZstdCompressor(level=3).compress(npy_bytes(ep.data))
        writer.add_attachment(0, 0, "signals.npy.zst", "application/x-npy+zstd", packed)
        for name, record in records["metadata"].items():
            writer.add_metadata(name, {k: v for k, v in record.items() if name != "vvenv" or k == "version"})
        writer.finish()
    old = read_episode(legacy)
    assert old.data.tobytes() == ep.data.tobytes() and old.columns == ep.columns and old.compact is False


def test_compact_campaign_is_in_the_manifest_and_resumes_without_mixing_modes(tmp_path, capsys):
    """A compact campaign resumes only as compact, a full one only as full: the other flag raises
    MixedRecordingModeError naming the file and --compact before anything is recorded."""
    specs = DATASET[:2]
    out = tmp_path / "compact"
    first = build_dataset(specs, out, progress=False, campaign="mini", compact=True)
    check_manifest(out, first, specs)
    assert first["compact"] is True and [e["compact"] for e in first["episodes"]] == [True, True]
    assert all(read_episode(episode_path(out, s)).compact for s in specs)
    before = snapshot(out)
    again = build_dataset(specs, out, progress=False, campaign="mini", compact=True)
    assert (again["totals"]["recorded_now"], again["totals"]["skipped_complete"]) == (0, 2)
    assert snapshot(out) == before

    episode_path(out, specs[1]).unlink()  # an interrupted campaign, resumed with the other flag
    with pytest.raises(MixedRecordingModeError, match="with --compact") as err:
        build_dataset(specs, out, progress=False)
    assert err.value.path == episode_path(out, specs[0]) and str(episode_path(out, specs[0])) in str(err.value)
    assert (err.value.found, err.value.wanted) == (True, False) and "compact=True" in str(err.value)
    assert recording_files(out) == [episode_path(out, specs[0])]  # nothing recorded in the other mode

    full = tmp_path / "full"
    build_dataset(specs[:1], full, progress=False)
    assert main(["record", "--campaign", "table2", "--limit", "1", "--compact", "--out", str(full)]) == 2
    assert "recorded without --compact" in capsys.readouterr().err
    assert recording_files(full) == [episode_path(full, specs[0])]


def test_record_env_flag_and_record_episodes_write_compact_files(tmp_path):
    out = tmp_path / "park.mcap"
    args = ["record", "--env", "vvenv/ParkingSteer-v0", "--speed-kph", "5", "--out", str(out), "--compact"]
    assert main(args) == 0
    ep = read_episode(out)
    assert ep.compact and mcap_records(out)["channels"] == [] and len(ep.data) == ep.metadata["samples"] > 1

    env = RecordEpisodes(STEP_ENV.make_env(max_episode_steps=15), tmp_path / "rl", compact=True)
    samples = drive(env, seed=3)
    env.close()
    ep = read_episode(tmp_path / "rl" / "episode_00000.mcap")
    assert ep.compact and validate_file(ep.path) == 0
    assert np.array_equal(ep["vx"], expected_columns(samples)["vx"]) and len(ep.data) == 16


@pytest.mark.parametrize("window", [1, 3])
def test_windowed_runs_every_item_with_at_most_window_in_flight(window):
    """The scheduler of build_dataset: never more than ``window`` tests submitted and unfinished (the memory of a
    thousand-car campaign stays flat), every item's result once, under its own index."""
    in_flight, most = set(), [0]

    def submit(spec):
        in_flight.add(spec)
        most[0] = max(most[0], len(in_flight))
        return spec

    def wait_any(handles):
        first = min(handles)  # finishes in submission order here; the real pools in any order
        in_flight.discard(first)
        return [(first, f"result {first}")]

    results = dict(_windowed(((i, 10 + i) for i in range(7)), submit, wait_any, window))
    assert results == {i: f"result {10 + i}" for i in range(7)}
    assert most[0] == window and not in_flight


# ------------------------------------------------------------------------------------------------ 4. interruption
def test_killed_campaign_leaves_only_complete_files_and_resumes(tmp_path):
    """SIGKILL a `vvenv record` run while it writes, then run it again: files that were complete before the kill
    are kept as they were, the rest are recorded, and no partial file ever carries the final name."""
    out = tmp_path / "campaign"
    n = 4  # the first Table 2 tests: DLCs at 10, 20, 30, 40 km/h (about 3, 1.3, 0.9, 0.7 s each)
    cmd = [sys.executable, "-m", "vvenv.cli", "record", "--campaign", "table2", "--limit", str(n)]
    cmd += ["--out", str(out), "--workers", "1"]
    with open(tmp_path / "log1", "w") as log:
        proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT)
        try:
            deadline = time.monotonic() + 90
            # kill once a file is finished and the next is being written
            while not (out.is_dir() and recording_files(out) and tmp_files(out)):
                assert proc.poll() is None, f"the run ended before it was killed: {(tmp_path / 'log1').read_text()}"
                assert time.monotonic() < deadline, "no .mcap appeared in 90 s"
                time.sleep(0.01)
            proc.send_signal(signal.SIGKILL)
        finally:
            proc.kill()
            proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL
    done = snapshot(out)
    assert 1 <= len(done) < n
    for path in recording_files(out):
        validate_file(path)  # every *.mcap is complete and valid
    partial = tmp_files(out)
    assert partial and all(p.name.endswith(".mcap.tmp") for p in partial)
    assert not any(p.with_suffix("").exists() for p in partial)  # the file being written has no final name yet

    rerun = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert rerun.returncode == 0, rerun.stderr[-2000:]
    assert f"{n} episodes in {out} ({n - len(done)} recorded now, {len(done)} already complete, 0 failed)" in (
        rerun.stdout
    )
    final = snapshot(out)
    assert len(final) == n and tmp_files(out) == []
    assert {k: final[k] for k in done} == done  # nothing completed was lost or rewritten
    manifest = json.loads((out / "manifest.json").read_text())
    assert [Path(e["file"]) for e in manifest["episodes"]] == recording_files(out)
    for path in recording_files(out):
        assert validate_file(path) == 1 + len(PER_STEP_TOPICS) * len(read_episode(path).data)


# ------------------------------------------------------------------------------------------------- 5. bad files
@pytest.fixture(scope="module")
def good_file(tmp_path_factory):
    """(bytes, summary) of a finished recording."""
    entry = record_test(short_spec("good", steps=150, seed=5), tmp_path_factory.mktemp("good"))
    path = Path(entry["file"])
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    return path.read_bytes(), summary


def assert_corrupt(call, path, problem=None):
    """``call(path)`` raises CorruptRecordingError naming ``path`` (and, optionally, matching ``problem``)."""
    with pytest.raises(CorruptRecordingError) as err:
        call(path)
    assert err.value.path == path and str(err.value).startswith(f"{path}: ")
    if problem is not None:
        assert re.search(problem, err.value.problem), err.value.problem
    return err.value


TRUNCATED = "truncated|not finished|no summary"


@pytest.mark.parametrize("size", [0, 4, 10, "half", "all but 20"])
def test_truncated_file_is_corrupt(good_file, tmp_path, size):
    data, _summary = good_file
    n = {"half": len(data) // 2, "all but 20": len(data) - 20}.get(size, size)
    bad = tmp_path / "cut.mcap"
    bad.write_bytes(data[:n])
    assert_corrupt(read_episode, bad, TRUNCATED)
    assert_corrupt(validate_file, bad, TRUNCATED)


def test_random_bytes_and_foreign_mcap_are_not_recordings(tmp_path):
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(np.random.default_rng(0).integers(0, 256, 5000, dtype=np.uint8).tobytes())
    assert_corrupt(read_episode, junk, "MCAP")
    assert_corrupt(validate_file, junk, "MCAP")

    from mcap.writer import Writer

    foreign = tmp_path / "foreign.mcap"
    with open(foreign, "wb") as f:
        writer = Writer(f)
        writer.start()
        writer.add_metadata("other", {"a": "b"})
        writer.finish()
    assert_corrupt(read_episode, foreign, "not a vvenv recording")


def _flipped(data: bytes, offset: int, mask: int = 0xFF) -> bytes:
    b = bytearray(data)
    b[offset] ^= mask
    return bytes(b)


@pytest.mark.parametrize("where", [0.1, 0.3, 0.5, 0.7, 0.9])
def test_flipped_byte_in_a_chunk_is_corrupt(good_file, tmp_path, where):
    """One flipped byte in the compressed messages of the chunk (the chunk CRC covers them)."""
    data, summary = good_file
    (chunk,) = summary.chunk_indexes
    # chunk record: opcode 1, length 8, start 8, end 8, uncompressed size 8, crc 4, compression 4 + n, records 8
    records = chunk.chunk_start_offset + 1 + 8 + 8 + 8 + 8 + 4 + 4 + len(chunk.compression) + 8
    bad = tmp_path / "flip.mcap"
    bad.write_bytes(_flipped(data, records + int(where * chunk.compressed_size)))
    assert_corrupt(read_episode, bad, "corrupt|CRC")  # read_episode checks the data-section CRC
    assert_corrupt(validate_file, bad, "corrupt|CRC")


def test_flipped_byte_in_the_signals_attachment_is_corrupt(good_file, tmp_path):
    """The signals are an attachment, which carries a CRC: read_episode (validate=True) checks the records it
    reads, so a flipped byte must not come back as silently different numbers."""
    data, summary = good_file
    (index,) = summary.attachment_indexes
    # attachment record: opcode 1, length 8, log time 8, create time 8, name 4 + n, media type 4 + n, data 8 + n
    start = index.offset + 1 + 8 + 8 + 8 + 4 + len(index.name) + 4 + len(index.media_type) + 8
    bad = tmp_path / "flip.mcap"
    bad.write_bytes(_flipped(data, start + index.data_size // 2, 0x01))
    assert_corrupt(read_episode, bad, "corrupt|CRC")
    assert_corrupt(validate_file, bad, "corrupt|CRC")


def test_changed_metadata_fails_the_data_section_crc(good_file, tmp_path):
    """validate_file checks the data section's CRC (documented), which covers the metadata records: a vehicle
    parameter changed by one digit is corruption."""
    data, summary = good_file
    (index,) = [m for m in summary.metadata_indexes if m.name == "vehicle"]
    record = data[index.offset : index.offset + index.length]
    at = index.offset + record.index(b'"mass": ') + len(b'"mass": ')
    assert chr(data[at]).isdigit()
    bad = tmp_path / "mass.mcap"
    bad.write_bytes(data[:at] + bytes([ord("0") + (data[at] - ord("0") + 1) % 10]) + data[at + 1 :])
    assert_corrupt(validate_file, bad, "corrupt|CRC")


def test_load_dataset_names_the_bad_file(good_file, tmp_path):
    data, _summary = good_file
    for name in ("a.mcap", "c.mcap"):
        (tmp_path / name).write_bytes(data)
    bad = tmp_path / "sub" / "b.mcap"
    bad.parent.mkdir()
    bad.write_bytes(data[: len(data) // 2])
    with pytest.raises(CorruptRecordingError) as err:
        load_dataset(tmp_path, where={"test_id": "good"})
    assert err.value.path == bad and str(err.value).startswith(f"{bad}: ")
    assert re.search(TRUNCATED, err.value.problem)
    bad.unlink()
    assert [e.path.name for e in load_dataset(tmp_path)] == ["a.mcap", "c.mcap"]


def test_resume_redoes_a_file_with_a_corrupted_chunk(good_file, tmp_path):
    """build_dataset re-records a file whose chunk is corrupted (its validity check must not crash)."""
    spec = short_spec("good", steps=150, seed=5)
    data, summary = good_file
    (chunk,) = summary.chunk_indexes
    records = chunk.chunk_start_offset + 1 + 8 + 8 + 8 + 8 + 4 + 4 + len(chunk.compression) + 8
    path = episode_path(tmp_path, spec)
    for where in (0.1, 0.5):
        path.write_bytes(_flipped(data, records + int(where * chunk.compressed_size)))
        manifest = build_dataset([spec], tmp_path, progress=False)
        assert (manifest["totals"]["recorded_now"], manifest["totals"]["skipped_complete"]) == (1, 0)
        assert path.read_bytes() == data


# ------------------------------------------------------------------------------------------------ 6. write errors
def test_output_under_a_regular_file_is_a_recording_error(tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    spec = short_spec("t1", steps=10)

    for out in (blocker, blocker / "sub"):
        with pytest.raises(RecordingError) as err:
            build_dataset([spec], out, progress=False)
        assert str(out) in str(err.value) and isinstance(err.value, OSError)

    with pytest.raises(RecordingError) as err:
        record_test(spec, blocker / "sub")
    assert str(blocker / "sub") in str(err.value)

    # a test's own sub-folder is blocked: the build stops with a RecordingError, not a failed test
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "grp").write_text("not a folder")
    with pytest.raises(RecordingError) as err:
        build_dataset([short_spec("grp/t1", steps=10)], tmp_path / "out", progress=False)
    assert str(tmp_path / "out" / "grp") in str(err.value)
    assert recording_files(tmp_path / "out") == [] and tmp_files(tmp_path / "out") == []

    target = blocker / "x.mcap"
    with pytest.raises(RecordingError) as err:
        EpisodeRecorder(target, {"test_id": "x"}, get_vehicle("e_class_sedan"), SensorConfig())
    assert str(target) in str(err.value)
    assert isinstance(err.value.__cause__, NotADirectoryError)


DISK_FULL = """
import resource, signal, sys
from math import inf  # the specs' repr: clearance=inf on courses without cones
from recorders import build_dataset
from vvenv.scenarios.campaigns import TestSpec

signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # get EFBIG from write() instead of being killed
resource.setrlimit(resource.RLIMIT_FSIZE, (200_000, 200_000))
build_dataset([{specs}], sys.argv[1], progress=False)
print("finished")
"""


@pytest.mark.parametrize(
    "big",
    [
        # about 350 kB; the whole chunk is written when the file is finished: fails in close()
        short_spec("big/at_close", steps=400, seed=7),
        # DLC at 10 km/h: 1 MB chunks are written while recording: fails in record()
        short_spec("big/while_recording", env_id="vvenv/DoubleLaneChange-v0", steps=2000, speed=10.0, seed=8),
    ],
    ids=["at_close", "while_recording"],
)
def test_disk_full_is_a_recording_error_and_keeps_complete_files(tmp_path, big):
    out = tmp_path / "out"
    small = short_spec("small", steps=30, seed=6)
    build_dataset([small], out, progress=False)
    before = snapshot(out)
    manifest = (out / "manifest.json").read_bytes()
    assert list(before.values())[0][1] < 200_000

    script = DISK_FULL.format(specs=f"{small!r}, {big!r}")
    run = subprocess.run([sys.executable, "-c", script, str(out)], capture_output=True, text=True, timeout=120)
    assert run.returncode != 0 and "finished" not in run.stdout
    final = episode_path(out, big)
    last = run.stderr.strip().splitlines()[-1]
    assert "RecordingError: " in last and str(final) in last, run.stderr[-3000:]  # names the file ...
    assert "File too large" in last  # ... and says what is wrong (EFBIG)
    assert not final.exists()
    assert tmp_files(out) in ([], [final.with_name(final.name + ".tmp")])  # at most the partial .tmp
    assert snapshot(out) == before  # the completed file is untouched
    assert (out / "manifest.json").read_bytes() == manifest


# ----------------------------------------------------------------------------------------------- 7. ray executor
@pytest.fixture(scope="module")
def ray_session():
    ray = pytest.importorskip("ray")
    if ray.is_initialized():
        ray.shutdown()
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        yield ray
    finally:
        ray.shutdown()


def test_ray_executor_gives_the_same_files_as_local(ray_session, tmp_path):
    specs = [
        short_spec("ray/a", steps=60, seed=21, vehicle="e_class_suv"),
        short_spec("ray/b", env_id="vvenv/ParkingSteer-v0", steps=50, speed=5.0, seed=22),
        short_spec("ray/c", steps=40, seed=23, speed=100.0),
    ]
    by_ray = build_dataset(specs, tmp_path / "ray", executor="ray", progress=False)
    assert ray_session.is_initialized()  # a session it did not start is left running
    local = build_dataset(specs, tmp_path / "local", workers=1, progress=False)
    assert by_ray["failures"] == [] and by_ray["totals"]["recorded_now"] == 3
    for spec in specs:
        assert sha256(episode_path(tmp_path / "ray", spec)) == sha256(episode_path(tmp_path / "local", spec))
    strip = lambda m: [{**e, "file": Path(e["file"]).name} for e in m["episodes"]]  # noqa: E731
    assert strip(by_ray) == strip(local)
    assert {**by_ray["totals"], "wall_s": 0} == {**local["totals"], "wall_s": 0}
    again = build_dataset(specs, tmp_path / "ray", executor="ray", progress=False)
    assert (again["totals"]["recorded_now"], again["totals"]["skipped_complete"]) == (0, 3)
