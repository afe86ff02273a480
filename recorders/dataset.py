"""Recording episodes and whole campaigns: the Gymnasium wrapper, one test to one file, the dataset builder.

Every file is written under a temporary name (``*.mcap.tmp``) and renamed when complete, so a file named
``*.mcap`` is always a finished recording. A re-run of a campaign keeps the files that are complete and
valid (CRCs checked) and redoes the rest; interrupted ``.tmp`` files are removed. ``compact=True`` records
files without the Foxglove channels (``recorders.mcap_io``); a folder holds one kind, a resume that would mix
them raises ``MixedRecordingModeError``.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import gymnasium as gym
from tqdm import tqdm

from recorders.mcap_io import (
    CorruptRecordingError,
    EpisodeRecorder,
    RecordingError,
    read_episode,
    recording_files,
    validate_file,
)
from vvenv.errors import UnknownNameError, VvenvError
from vvenv.files import write_atomic
from vvenv.scenarios.episode import run_test

TMP_SUFFIX = ".tmp"


class MixedRecordingModeError(VvenvError, ValueError):
    """A campaign resumed into a folder whose complete files were recorded in the other mode (compact or not)."""

    def __init__(self, path, found: bool, wanted: bool):
        self.path, self.found, self.wanted = Path(path), found, wanted
        flag = lambda compact: "with --compact" if compact else "without --compact"  # noqa: E731
        super().__init__(
            f"{path} was recorded {flag(found)} (compact={found}), this run is {flag(wanted)}: a folder holds one "
            f"kind of recording; resume it {flag(found)} (build_dataset(..., compact={found})) or record into "
            "another folder"
        )


def _episode_metadata(env, extra: dict | None = None) -> dict:
    inner = env.unwrapped
    config = inner.config
    return {
        "env_id": env.spec.id if env.spec is not None else type(inner).__name__,
        "maneuver": inner.maneuver,
        "vehicle": inner.vehicle.name,
        "surface": config.surface,
        "grade": config.grade,
        "speed_kph": config.speed_kph,
        "initial_speed_kph": config.initial_speed_kph,
        "mirror": config.mirror,
        "action_mode": inner.action_mode,
        # This episode's draws of the sensor mounting and the wheels (the settings are in the sensors record).
        "imu_misalignment_rad": list(inner.simulator.sensor_model.misalignment),
        "tire_radius_offset": list(inner.simulator.radius_offset),
        **(extra or {}),
    }


def _open_recorder(env, path: Path, metadata: dict, compact: bool) -> EpisodeRecorder:
    inner = env.unwrapped
    return EpisodeRecorder(
        path,
        metadata,
        inner.vehicle,
        inner.sensor_config,
        course=inner.course,
        action_size=int(inner.action_space.shape[0]),
        compact=compact,
    )


def _finish(recorder: EpisodeRecorder, final: Path, status: str = "complete") -> None:
    recorder.close(status)
    if status == "complete":
        os.replace(recorder.path, final)  # atomic: a *.mcap name only ever holds a finished file


class RecordEpisodes(gym.Wrapper):
    """Records every episode of ``env`` (any vvenv env, e.g. an RL rollout) to
    ``folder/<prefix>_<episode:05d>.mcap``, with the same recorder as the dataset builder.

    ``metadata`` is added to each episode's record; the reset seed is recorded too. ``compact``: files
    without the Foxglove channels (``EpisodeRecorder``).
    """

    def __init__(
        self, env: gym.Env, folder, prefix: str = "episode", metadata: dict | None = None, compact: bool = False
    ):
        super().__init__(env)
        self.compact = compact
        self.folder = Path(folder)
        try:
            self.folder.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise RecordingError(f"cannot create folder {self.folder}: {err.strerror or err}") from err
        self.prefix, self.extra = prefix, dict(metadata or {})
        self.episode = -1
        self._recorder: EpisodeRecorder | None = None
        self._final: Path | None = None

    def reset(self, *, seed=None, options=None):
        self._end_episode("interrupted: reset before the episode ended")
        obs, info = self.env.reset(seed=seed, options=options)
        self.episode += 1
        self._final = self.folder / f"{self.prefix}_{self.episode:05d}.mcap"
        metadata = _episode_metadata(self.env, {**self.extra, "seed": seed, "episode": self.episode})
        tmp = self._final.with_name(self._final.name + TMP_SUFFIX)
        self._recorder = _open_recorder(self.env, tmp, metadata, self.compact)
        self._recorder.record(obs, None, 0.0, info)
        return obs, info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._recorder.record(obs, action, reward, info)
        if terminated or truncated:
            self._end_episode("complete")
        return obs, reward, terminated, truncated, info

    def _end_episode(self, status: str) -> None:
        if self._recorder is not None:
            _finish(self._recorder, self._final, status)
            self._recorder = None

    def close(self):
        self._end_episode("interrupted: env closed before the episode ended")
        super().close()


def episode_path(out, spec) -> Path:
    """Where a campaign test is recorded: ``out/<test_id>.mcap``."""
    return Path(out) / f"{spec.test_id}.mcap"


def record_test(spec, out, compact: bool = False) -> dict:
    """Drive one campaign test with its scripted driver (``vvenv.scenarios.episode.run_test``) and record it
    (``compact``: without the Foxglove channels); returns its manifest entry."""
    final = episode_path(out, spec)
    try:
        final.parent.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise RecordingError(f"cannot create folder {final.parent}: {err.strerror or err}") from err
    tmp = final.with_name(final.name + TMP_SUFFIX)
    recorders: list[EpisodeRecorder] = []

    def on_reset(env, obs, info):
        metadata = _episode_metadata(
            env,
            {
                "test_id": spec.test_id,
                "row": spec.row,
                "seed": spec.seed,
                "feasible": spec.feasible,
                "marginal": spec.marginal,
            },
        )
        recorders.append(_open_recorder(env, tmp, metadata, compact))
        recorders[0].record(obs, None, 0.0, info)

    def on_step(obs, action, reward, terminated, truncated, info):
        recorders[0].record(obs, action, reward, info)

    try:
        result = run_test(spec, on_step=on_step, on_reset=on_reset)
        recorder = recorders.pop()
        recorder.metadata.update(
            completed=result.completed, termination=result.info["termination"], duration_s=result.info["time"]
        )
        _finish(recorder, final)
    finally:
        if recorders:  # an exception: finish the file as interrupted, never under the final name
            try:
                recorders.pop().close("interrupted")
            except RecordingError:
                pass
    return _entry(spec, final)


def _entry(spec, path: Path) -> dict:
    episode = read_episode(path, validate=False)
    meta = episode.metadata
    return {
        "test_id": spec.test_id,
        "file": str(path),
        "row": spec.row,
        "vehicle": spec.vehicle_name,
        "surface": spec.surface,
        "grade": spec.grade,
        "speed_kph": spec.speed_kph,
        "feasible": spec.feasible,
        "completed": meta.get("completed"),
        "termination": meta.get("termination"),
        "samples": meta.get("samples"),
        "duration_s": meta.get("duration_s"),
        "bytes": path.stat().st_size,
        "compact": episode.compact,
    }


def _is_complete(path: Path) -> bool:
    if not path.exists():
        return False
    try:
        validate_file(path)
        return True
    except CorruptRecordingError:
        return False


def _check_mode(out: Path, compact: bool) -> None:
    """Raise ``MixedRecordingModeError`` before anything is recorded when the folder's recordings are of the
    other mode: every run checks this, so the first readable file tells the folder's mode."""
    for path in recording_files(out):
        try:
            found = read_episode(path, validate=False).compact
        except CorruptRecordingError:
            continue  # redone by the run
        if found != compact:
            raise MixedRecordingModeError(path, found, compact)
        return


def _record_or_fail(spec, out, compact: bool) -> tuple[dict | None, dict | None]:
    """(entry, None) when recorded, (None, failure) when the test raised (other than a write error)."""
    try:
        return record_test(spec, out, compact), None
    except RecordingError:
        raise
    except Exception as err:  # a test that breaks must not lose the others; the reason goes in the manifest
        return None, {"test_id": spec.test_id, "reason": f"{type(err).__name__}: {err}"}


def build_dataset(
    specs,
    out,
    workers: int = 1,
    executor: str = "local",
    progress: bool = True,
    campaign: str = "",
    total: int | None = None,
    compact: bool = False,
):
    """Record every test of ``specs`` under ``out`` and write ``out/manifest.json``; returns the manifest.

    ``specs`` may be a list or any iterable, e.g. the generator of ``vvenv record --campaign fleet --cars N``:
    it is consumed once, and only a window of tests (``WINDOW_PER_WORKER`` per worker) is in flight at a time,
    so the memory stays flat over thousands of tests (the manifest keeps one small entry per test); ``total``
    sizes the progress bar when ``specs`` has no length. Tests whose file is already complete and valid are
    skipped (resume). ``executor`` is ``"local"`` (``workers`` processes) or ``"ray"`` (a Ray cluster;
    ``ray.init()`` connects to ``RAY_ADDRESS`` or starts a local one). Write errors (no permission, disk full)
    stop the build with a ``RecordingError``; completed files are kept. ``compact``: files without the Foxglove
    channels (the same arrays for ``load_dataset``, about half the bytes); recorded in the manifest and in each
    entry. A complete file of the other mode raises ``MixedRecordingModeError`` (a resume must not mix them).
    """
    out = Path(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise RecordingError(f"cannot create output folder {out}: {err.strerror or err}") from err
    if not os.access(out, os.W_OK):
        raise RecordingError(f"output folder {out} is not writable")
    for stale in out.rglob(f"*.mcap{TMP_SUFFIX}"):
        stale.unlink()  # an interrupted run's partial file
    _check_mode(out, compact)
    total = len(specs) if total is None and hasattr(specs, "__len__") else total
    start = time.perf_counter()
    entries: list[tuple[int, dict]] = []  # (position in specs, manifest entry)
    failures: list[dict] = []
    skipped = 0
    bar = tqdm(total=total, unit="episode", disable=not progress)

    def todo():
        nonlocal skipped
        for i, spec in enumerate(specs):
            path = episode_path(out, spec)
            if _is_complete(path):
                entry = _entry(spec, path)
                if entry["compact"] != compact:
                    raise MixedRecordingModeError(path, entry["compact"], compact)
                entries.append((i, entry))
                skipped += 1
                bar.update()
            else:
                yield i, spec

    try:
        for i, (entry, failure) in _run(todo(), out, workers, executor, compact):
            if entry is not None:
                entries.append((i, entry))
            else:
                failures.append(failure)
            bar.update()
    finally:
        bar.close()
    entries.sort(key=lambda pair: pair[0])
    episodes = [entry for _, entry in entries]
    manifest = {
        "campaign": campaign,
        "compact": compact,
        "episodes": episodes,
        "failures": failures,
        "totals": {
            "episodes": len(episodes),
            "recorded_now": len(episodes) - skipped,
            "skipped_complete": skipped,
            "failed": len(failures),
            "samples": sum(e["samples"] or 0 for e in episodes),
            "bytes": sum(e["bytes"] for e in episodes),
            "vehicles": sorted({e["vehicle"] for e in episodes}),
            "wall_s": round(time.perf_counter() - start, 3),
        },
    }
    write_atomic(out / "manifest.json", json.dumps(manifest, indent=2))
    return manifest


WINDOW_PER_WORKER = 4  # tests in flight per worker: enough to keep it busy, few enough to keep memory flat


def _windowed(items, submit, wait_any, window: int):
    """Run ``items`` (index, spec) with at most ``window`` in flight: ``submit(spec)`` gives a handle,
    ``wait_any(handles)`` the finished ones as (handle, result); yields (index, result) as they finish."""
    in_flight = {}
    for i, spec in items:
        in_flight[submit(spec)] = i
        while len(in_flight) >= window:
            for handle, result in wait_any(list(in_flight)):
                yield in_flight.pop(handle), result
    while in_flight:
        for handle, result in wait_any(list(in_flight)):
            yield in_flight.pop(handle), result


def _run(items, out, workers: int, executor: str, compact: bool):
    """(index, (entry, failure)) of each (index, spec) of ``items``, in the order they finish."""
    if executor == "ray":
        yield from _run_ray(items, out, compact)
    elif executor == "local" and workers <= 1:
        for i, spec in items:
            yield i, _record_or_fail(spec, out, compact)
    elif executor == "local":
        from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

        def wait_any(futures):
            done, _ = wait(futures, return_when=FIRST_COMPLETED)
            return [(f, f.result()) for f in done]

        with ProcessPoolExecutor(workers) as pool:
            submit = lambda spec: pool.submit(_record_or_fail, spec, out, compact)  # noqa: E731
            yield from _windowed(items, submit, wait_any, WINDOW_PER_WORKER * workers)
    else:
        raise UnknownNameError("executor", executor, ["local", "ray"])


def _run_ray(items, out, compact: bool):
    try:
        import ray
    except ImportError as err:
        raise RecordingError("--executor ray needs Ray: pip install 'vvenv[ray]'") from err
    started = not ray.is_initialized()
    if started:
        ray.init(log_to_driver=False, include_dashboard=False)
    try:
        task = ray.remote(_record_or_fail)

        def wait_any(refs):
            ready, _ = ray.wait(refs, num_returns=1)
            return [(ref, ray.get(ref)) for ref in ready]

        cpus = max(1, int(ray.cluster_resources().get("CPU", 1)))
        submit = lambda spec: task.remote(spec, str(out), compact)  # noqa: E731
        yield from _windowed(items, submit, wait_any, WINDOW_PER_WORKER * cpus)
    finally:
        if started:
            ray.shutdown()
