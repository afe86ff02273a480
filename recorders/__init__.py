"""Episode recorders (MCAP, viewable in Foxglove), the reader into numpy, and the dataset builder."""

from recorders.dataset import MixedRecordingModeError, RecordEpisodes, build_dataset, episode_path, record_test
from recorders.mcap_io import (
    CorruptRecordingError,
    Episode,
    EpisodeRecorder,
    RecordingError,
    load_dataset,
    read_episode,
    recording_files,
    stack,
    validate_file,
)

__all__ = [
    "CorruptRecordingError",
    "Episode",
    "EpisodeRecorder",
    "MixedRecordingModeError",
    "RecordEpisodes",
    "RecordingError",
    "build_dataset",
    "episode_path",
    "load_dataset",
    "read_episode",
    "record_test",
    "recording_files",
    "stack",
    "validate_file",
]
