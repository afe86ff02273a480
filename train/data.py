"""The data side of training: recordings loaded and checked (``load_episodes``), the split by test group
(``split_groups``, ``split``) and the identities of an episode (``episode_id``, ``car_of``, ``group_key``)."""

from __future__ import annotations

import math
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from recorders import CorruptRecordingError, read_episode, recording_files
from train.features import DatasetError, check_episode

__all__ = ["Split", "car_of", "episode_id", "group_key", "load_episodes", "split", "split_groups"]


def car_of(episode) -> str:
    """The name of an episode's car (what the online stiffness identification is kept per)."""
    return str(episode.metadata.get("vehicle") or episode.vehicle.get("name"))


def episode_id(episode) -> str:
    """A recording's identity across machines and folders: its test id, else its file name."""
    return str(episode.metadata.get("test_id") or episode.path.name)


def load_episodes(folders, exclude_vehicles=(), rate_hz: float = 100.0) -> tuple[list, list[dict]]:
    """All recordings of ``folders`` at ``rate_hz`` [Hz], and the ones left out: episodes that cannot be used
    (corrupt files, missing channels or parameters, NaN, another sample rate) are excluded and reported
    ({"file", "reason"}), never used; those of ``exclude_vehicles`` are skipped."""
    episodes, excluded = [], []
    for folder in folders:
        if not Path(folder).exists():
            raise DatasetError(f"data folder {folder} does not exist (record one with `vvenv record`)")
        for path in recording_files(folder):
            try:
                episode = read_episode(path)
                if episode.metadata.get("vehicle") in exclude_vehicles:
                    continue
                check_episode(episode, rate_hz)
            except (DatasetError, CorruptRecordingError) as err:
                excluded.append({"file": str(path), "reason": str(err)})
                continue
            episodes.append(episode)
    if not episodes:
        raise DatasetError(f"no usable episodes in {list(folders)}")
    return episodes, excluded


def group_key(episode) -> tuple:
    """The tests that are twins of each other: same (row, vehicle, speed, surface, grade); only the noise
    seed, the run-up speed or the turning direction differ. A split never separates a group."""
    m = episode.metadata
    return (m.get("row", "?"), m.get("vehicle", "?"), m.get("speed_kph"), m.get("surface"), m.get("grade"))


def split_groups(episodes, share: float, seed: int) -> tuple[list, list]:
    """(kept, held out): per campaign and row, whole test groups are held out, drawn at random until they hold
    ``share`` of the row's tests (at least one group where the row has 3+ groups, none with ``share`` 0). Each
    row draws from its own generator, so adding another campaign's tests leaves this one's split alone. A small
    campaign whose rows all have fewer than 3 groups (the demo's) is stratified by manoeuvre instead."""
    kept, held = _split_by(episodes, share, seed, "row")
    if share > 0 and not held:
        kept, held = _split_by(episodes, share, seed, "maneuver")
    return kept, held


def _split_by(episodes, share: float, seed: int, stratum: str) -> tuple[list, list]:
    by_row: dict[str, dict[tuple, list]] = {}
    for e in episodes:
        campaign = str(e.metadata.get("test_id") or "").split("/")[0]  # "" for a recording without a test id
        key = group_key(e)[0] if stratum == "row" else e.metadata.get("maneuver", "?")
        by_row.setdefault(f"{campaign}/{key}", {}).setdefault(group_key(e), []).append(e)
    kept, held = [], []
    for row in sorted(by_row):
        rng = np.random.default_rng([seed, zlib.crc32(row.encode())])
        groups = sorted(by_row[row].values(), key=lambda g: sorted(str(e.path) for e in g))
        total = sum(len(g) for g in groups)
        order = rng.permutation(len(groups))
        wanted = 0 if share <= 0 or len(groups) < 3 else max(1, math.floor(share * total + 0.5))
        taken = 0
        for i in order:
            if taken < wanted:
                held += groups[i]
                taken += len(groups[i])
            else:
                kept += groups[i]
    return kept, held


@dataclass(frozen=True)
class Split:
    """The episodes of a training run by role: ``train`` (fitted on), ``validation`` (early stopping) and
    ``test`` (held out for the evaluation); no two share a test group (``group_key``)."""

    train: list
    validation: list
    test: list


def split(episodes, test_share: float, validation_share: float, seed: int) -> Split:
    """Hold out ``test_share`` of the test groups, then ``validation_share`` of the rest (``split_groups``, seeds
    ``seed`` and ``seed + 1``); ``DatasetError`` when no validation group is left."""
    fit_eps, test_eps = split_groups(episodes, test_share, seed)
    train_eps, val_eps = split_groups(fit_eps, validation_share, seed + 1)
    if not val_eps:
        raise DatasetError(f"too few test groups for a validation split ({len(fit_eps)} training tests)")
    return Split(train_eps, val_eps, test_eps)
