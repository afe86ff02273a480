"""MCAP files of episodes: the recorder that writes one, and the reader that loads them into numpy.

A file holds, for Foxglove: ``/tf`` (``foxglove.FrameTransform`` world -> base_link, protobuf) and
``/scene`` (``foxglove.SceneUpdate``: the car in base_link, the cones and the reference path in world) and
own JSON channels ``/imu``, ``/wheels``, ``/steering``, ``/road``, ``/truth`` per step; for numpy: a
batched copy of every signal (``recorders.signals``) as one zstd-compressed attachment of byte planes
(``signals.planes.npy.zst``, ``pack_signals``), and metadata records ``episode``, ``vehicle``, ``sensors``,
``columns`` and ``vvenv`` (package version, whether the file is compact). All times are simulation time in
integer nanoseconds, so the same episode gives the same bytes.

A compact file (``EpisodeRecorder(..., compact=True)``, ``vvenv record --compact``) holds only what the
loader reads, the attachment and the metadata, no channels: about half the bytes (Table 2: ~385 instead of
~770 B per sample), nothing to view in Foxglove, and ``read_episode`` gives the same arrays as from a full file.
"""

from __future__ import annotations

import io
import json
import math
import operator
import os
import struct
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import zstandard

from recorders.mcap_writer import ChunkedWriter
from recorders.signals import columns as signal_columns
from recorders.signals import row as signal_row
from vvenv.errors import VvenvError
from vvenv.simulator.vehicles import WHEELS

SIGNALS_ATTACHMENT = "signals.planes.npy.zst"  # attachments are not compressed by MCAP: zstd of .npy bytes
SIGNALS_MEDIA_TYPE = "application/x-npy+zstd"
LEGACY_SIGNALS_ATTACHMENT = "signals.npy.zst"  # files from before the byte planes: the float64 .npy itself
LIBRARY = "vvenv"


class RecordingError(VvenvError, OSError):
    """A recording cannot be written (no permission, disk full, ...); the message names the file."""


class CorruptRecordingError(VvenvError, ValueError):
    """A file is not a complete, valid vvenv recording (truncated, corrupted, wrong content)."""

    def __init__(self, path, problem: str):
        self.path, self.problem = Path(path), problem
        super().__init__(f"{path}: {problem}")


# The per-step JSON channels, as (field, columns of the signal row); one column is a number, several an array.
JSON_TOPICS: dict[str, tuple[tuple[str, tuple[str, ...]], ...]] = {
    "/imu": tuple((k, (k,)) for k in ("ax", "ay", "az", "roll_rate", "pitch_rate", "yaw_rate")),
    "/wheels": tuple(
        (k, tuple(f"{c}_{w}" for w in WHEELS))
        for k, c in (("omega", "omega"), ("drive_torque", "drive_torque"), ("brake_torque", "brake_torque"))
    ),
    "/steering": (
        ("steering_wheel_angle", ("steering_wheel_angle",)),
        ("road_wheel_angle", ("road_wheel_angle_fl", "road_wheel_angle_fr")),
    ),
    "/road": (("grade", tuple(f"grade_{w}" for w in WHEELS)), ("mu", tuple(f"mu_{w}" for w in WHEELS))),
    "/truth": (
        ("vx", ("vx",)),
        ("vy", ("vy",)),
        ("yaw_rate", ("yaw_rate_true",)),
        ("sideslip", ("sideslip",)),
        ("slip_ratio", tuple(f"slip_ratio_{w}" for w in WHEELS)),
        ("slip_angle", tuple(f"slip_angle_{w}" for w in WHEELS)),
        ("normal_load", tuple(f"normal_load_{w}" for w in WHEELS)),
    ),
}


def _json_schema(topic: str) -> bytes:
    number = {"type": "number"}
    properties = {
        name: number if len(cols) == 1 else {"type": "array", "items": number, "minItems": len(cols)}
        for name, cols in JSON_TOPICS[topic]
    }
    if topic == "/road":
        properties["surface"] = {"type": "array", "items": {"type": "string"}}
    return json.dumps({"type": "object", "properties": properties, "required": sorted(properties)}).encode()


def _json_template(topic: str) -> str:
    """A %-format string of the topic's JSON with 6 significant digits per number (these channels are for
    viewing; the batched copy is exact, and full 17-digit floats do not compress)."""
    parts = []
    for name, cols in JSON_TOPICS[topic]:
        value = "%.6g" if len(cols) == 1 else "[" + ",".join(["%.6g"] * len(cols)) + "]"
        parts.append(f'"{name}":{value}')
    if topic == "/road":
        parts.append('"surface":%s')
    return "{" + ",".join(parts) + "}"


def _quaternion(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """(x, y, z, w) of the z-y-x Euler angles [rad]."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
        cr * cp * cy + sr * sp * sy,
    )


def _ns(seconds: float) -> int:
    return int(round(seconds * 1e9))


def pack_signals(data: np.ndarray) -> bytes:
    """The signals attachment of (samples, columns) float64 ``data``: a .npy of uint8 (columns, 8, samples),
    byte k (little-endian) of every value of a column in time order, zstd-compressed (level 3). Lossless; the
    byte planes compress where row-major float64 does not (slowly varying columns, the zero low bytes of
    float32 observations): Table 2, 383 instead of 485 B per sample."""
    values = np.ascontiguousarray(data, dtype="<f8")
    planes = np.ascontiguousarray(values.view(np.uint8).reshape(*values.shape, 8).transpose(1, 2, 0))
    buffer = io.BytesIO()
    np.save(buffer, planes, allow_pickle=False)
    return zstandard.ZstdCompressor(level=3).compress(buffer.getvalue())


def unpack_signals(packed: bytes, name: str = SIGNALS_ATTACHMENT) -> np.ndarray:
    """(samples, columns) float64 of an attachment ``name`` written by ``pack_signals`` (or the legacy one).
    Raises ``ValueError`` or ``zstandard.ZstdError`` on bytes that are not one."""
    array = np.load(io.BytesIO(zstandard.ZstdDecompressor().decompress(packed)), allow_pickle=False)
    if name == LEGACY_SIGNALS_ATTACHMENT:
        return array
    if array.dtype != np.uint8 or array.ndim != 3 or array.shape[1] != 8:
        raise ValueError(f"signal byte planes of dtype {array.dtype}, shape {array.shape}")
    columns, _, samples = array.shape
    return np.ascontiguousarray(array.transpose(2, 0, 1)).view("<f8").reshape(samples, columns)


class EpisodeRecorder:
    """Writes one episode to an MCAP file; a context manager that always finishes the file.

    Args:
        path: the file to write.
        metadata: episode description (JSON-able): test id, env id, manoeuvre, surface, grade, speed, seed.
        vehicle: the VehicleParams (recorded, and the car's box in the scene).
        sensors: the SensorConfig (recorded).
        course: the env's course (cones and reference path in the scene), optional.
        action_size: number of values per action.
        compact: write only the signals attachment and the metadata (what ``read_episode`` reads), no
            channels for Foxglove: about half the bytes, the same loaded arrays.

    ``record(obs, action, reward, info)`` after ``reset`` (with ``action=None``, reward 0) and each step.
    If the block raises, the file is still finished, with ``episode.status`` = "interrupted".
    """

    def __init__(self, path, metadata: dict, vehicle, sensors, course=None, action_size: int = 2, compact=False):
        self.path = Path(path)
        self.metadata = dict(metadata)
        self.vehicle, self.sensors, self.course = vehicle, sensors, course
        self.action_size = action_size
        self.compact = bool(compact)
        self.columns = signal_columns(action_size)
        self.rows: list[list[float]] = []
        try:
            self._file = open(self.path, "wb")  # noqa: SIM115 (closed in close())
        except OSError as err:
            raise RecordingError(f"cannot create {self.path}: {err.strerror or err}") from err
        self._writer = ChunkedWriter(self._file)  # mcap's Writer(compression=ZSTD, enable_data_crcs=True) bytes
        self._writer.start(profile="", library=LIBRARY)
        self._channels = {}
        self._json_topics = []
        if not self.compact:
            self._register()
        self._closed = False
        from vvenv.simulator.surfaces import SURFACES

        self._mu = {name: s.mu for name, s in SURFACES.items()}

    # ---------------------------------------------------------------- channels
    def _register(self) -> None:
        from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
        from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
        from mcap_protobuf.schema import build_file_descriptor_set

        w = self._writer
        for topic, message in (("/tf", FrameTransform), ("/scene", SceneUpdate)):
            schema = w.register_schema(
                name=message.DESCRIPTOR.full_name,
                encoding="protobuf",
                data=build_file_descriptor_set(message).SerializeToString(deterministic=True),
            )
            self._channels[topic] = w.register_channel(topic=topic, message_encoding="protobuf", schema_id=schema)
        index = {name: i for i, (name, _unit) in enumerate(self.columns)}
        for topic in JSON_TOPICS:
            schema = w.register_schema(
                name=f"vvenv.{topic.strip('/')}", encoding="jsonschema", data=_json_schema(topic)
            )
            channel = w.register_channel(topic=topic, message_encoding="json", schema_id=schema)
            self._channels[topic] = channel
            columns = operator.itemgetter(*(index[c] for _name, cols in JSON_TOPICS[topic] for c in cols))
            self._json_topics.append((topic, channel, _json_template(topic), columns))
        # One FrameTransform for every step: each step sets all its fields, so its bytes equal a new one's.
        self._tf = FrameTransform(parent_frame_id="world", child_frame_id="base_link")
        self._surfaces_json: dict[tuple[str, ...], str] = {}  # the /road "surface" JSON of each combination

    def _scene(self, t_ns: int) -> bytes:
        from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

        update = SceneUpdate()
        v = self.vehicle
        car = update.entities.add(id="car", frame_id="base_link", frame_locked=True)
        car.timestamp.FromNanoseconds(t_ns)
        cube = car.cubes.add()
        cube.size.x, cube.size.y, cube.size.z = v.body_length, v.body_width, v.body_height
        cube.pose.position.z = 0.5 * v.body_height - v.cg_height
        cube.pose.orientation.w = 1.0
        cube.color.r, cube.color.g, cube.color.b, cube.color.a = 0.8, 0.1, 0.1, 0.9
        if self.course is not None:
            road = update.entities.add(id="course", frame_id="world")
            road.timestamp.FromNanoseconds(t_ns)
            for cx, cy in self.course.cones:
                cone = road.cylinders.add()
                cone.pose.position.x, cone.pose.position.y, cone.pose.position.z = float(cx), float(cy), 0.35
                cone.pose.orientation.w = 1.0
                cone.size.x, cone.size.y, cone.size.z = 0.3, 0.3, 0.7
                cone.bottom_scale, cone.top_scale = 1.0, 0.2
                cone.color.r, cone.color.g, cone.color.b, cone.color.a = 1.0, 0.5, 0.0, 1.0
            line = road.lines.add(type=0, thickness=0.1, scale_invariant=False)  # LINE_STRIP
            line.pose.orientation.w = 1.0
            line.color.r, line.color.g, line.color.b, line.color.a = 0.9, 0.9, 0.3, 1.0
            path = self.course.path
            step = max(1, len(path.x) // 2000)
            for x, y in zip(path.x[::step], path.y[::step], strict=True):
                point = line.points.add()
                point.x, point.y = float(x), float(y)
        return update.SerializeToString(deterministic=True)

    def _transform(self, t_ns: int, truth) -> bytes:
        tf = self._tf
        tf.timestamp.FromNanoseconds(t_ns)
        tf.translation.x, tf.translation.y, tf.translation.z = truth.position
        tf.rotation.x, tf.rotation.y, tf.rotation.z, tf.rotation.w = _quaternion(truth.roll, truth.pitch, truth.yaw)
        return tf.SerializeToString(deterministic=True)

    # ---------------------------------------------------------------- recording
    def record(self, obs: dict, action, reward: float, info: dict) -> None:
        """Record one sample: the observation, the action that led to it (None at reset), reward, info."""
        if action is None:
            action = np.zeros(self.action_size)
        row = signal_row(info["time"], obs, action, reward, info, self._mu)
        self.rows.append(row)
        if self.compact:
            return
        t_ns = _ns(info["time"])
        truth = info["truth"]
        messages = []
        if len(self.rows) == 1:
            messages.append((self._channels["/scene"], self._scene(t_ns)))
        messages.append((self._channels["/tf"], self._transform(t_ns, truth)))
        for topic, channel, template, columns in self._json_topics:
            values = columns(row)
            if topic == "/road":
                surfaces = self._surfaces_json.get(truth.surface)
                if surfaces is None:
                    surfaces = self._surfaces_json[truth.surface] = json.dumps(list(truth.surface))
                values += (surfaces,)
            messages.append((channel, (template % values).encode()))
        add = self._writer.add_message
        try:
            for channel, data in messages:
                add(channel, t_ns, data, t_ns)
        except OSError as err:
            raise RecordingError(f"cannot write {self.path}: {err.strerror or err}") from err

    def close(self, status: str = "complete") -> None:
        """Write the batched signals and the metadata, and finish the file (idempotent)."""
        if self._closed:
            return
        self._closed = True
        try:
            data = np.array(self.rows, dtype=np.float64).reshape(-1, len(self.columns))
            t_ns = _ns(data[-1, 0]) if len(data) else 0
            w = self._writer
            w.add_attachment(t_ns, t_ns, SIGNALS_ATTACHMENT, SIGNALS_MEDIA_TYPE, pack_signals(data))
            import vvenv

            episode = {**self.metadata, "status": status, "samples": len(data)}
            w.add_metadata("episode", {k: json.dumps(v) for k, v in sorted(episode.items())})
            w.add_metadata("vehicle", {"json": json.dumps(self.vehicle.to_dict(), sort_keys=True)})
            w.add_metadata("sensors", {"json": json.dumps(asdict(self.sensors), sort_keys=True)})
            w.add_metadata("columns", {"json": json.dumps([list(c) for c in self.columns])})
            w.add_metadata("vvenv", {"version": vvenv.__version__, "compact": json.dumps(self.compact)})
            w.finish()
            self._file.flush()
            os.fsync(self._file.fileno())
        except OSError as err:
            raise RecordingError(f"cannot write {self.path}: {err.strerror or err} (disk full?)") from err
        finally:
            self._file.close()

    def __enter__(self) -> EpisodeRecorder:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close("complete" if exc_type is None else f"interrupted: {exc_type.__name__}")


@dataclass(frozen=True, eq=False)
class Episode:
    """A recording loaded into numpy.

    Attributes:
        path: the file; metadata: the ``episode`` record (test id, env, surface, speed, seed, status, ...);
        vehicle: the vehicle parameters (dict); columns, units: names and units of ``data``'s columns;
        data: (samples, columns) float64; compact: the file holds no Foxglove channels (``compact=True``).
    """

    path: Path
    metadata: dict
    vehicle: dict
    sensors: dict
    columns: tuple[str, ...]
    units: tuple[str, ...]
    data: np.ndarray = field(repr=False)
    compact: bool = False

    def __getitem__(self, name: str) -> np.ndarray:
        """One column by name."""
        try:
            return self.data[:, self.columns.index(name)]
        except ValueError:
            raise KeyError(f"{self.path}: no column {name!r}; columns: {', '.join(self.columns)}") from None

    def select(self, names) -> np.ndarray:
        """Several columns, in the order given: (samples, len(names))."""
        return np.stack([self[n] for n in names], axis=1)

    def to_dataframe(self):
        """A pandas DataFrame with columns named ``name [unit]``."""
        import pandas as pd

        return pd.DataFrame(self.data, columns=[f"{c} [{u}]" for c, u in zip(self.columns, self.units, strict=True)])


def read_episode(path, validate: bool = True) -> Episode:
    """Load one recording: its batched signals and metadata. With ``validate`` the data-section CRC (every
    record, the signals attachment included) is checked. Raises ``CorruptRecordingError`` naming the file
    and what is wrong."""
    from mcap.exceptions import McapError
    from mcap.reader import make_reader

    path = Path(path)
    try:
        with open(path, "rb") as f:
            reader = make_reader(f, validate_crcs=validate)
            summary = reader.get_summary()
            if summary is None:
                raise CorruptRecordingError(path, "no summary section (the file was not finished)")
            records = {m.name: m.metadata for m in reader.iter_metadata()}
            names = (SIGNALS_ATTACHMENT, LEGACY_SIGNALS_ATTACHMENT)
            attachments = [a for a in reader.iter_attachments() if a.name in names]
    except CorruptRecordingError:
        raise
    except FileNotFoundError:
        raise
    except (McapError, ValueError, OSError, EOFError, KeyError, IndexError, struct.error, zstandard.ZstdError) as err:
        raise CorruptRecordingError(path, f"truncated or corrupted MCAP ({type(err).__name__}: {err})") from err
    if validate:
        _check_data_section_crc(path)  # the mcap reader checks chunk CRCs only: this covers the attachment
    if not attachments or "episode" not in records or "columns" not in records:
        raise CorruptRecordingError(path, "not a vvenv recording (no signals attachment or metadata)")
    try:
        data = unpack_signals(attachments[0].data, attachments[0].name)
        compact = json.loads(records.get("vvenv", {}).get("compact", "false")) is True
        cols = json.loads(records["columns"]["json"])
        metadata = {k: json.loads(v) for k, v in records["episode"].items()}
        vehicle = json.loads(records["vehicle"]["json"])
        sensors = json.loads(records["sensors"]["json"])
    except (ValueError, KeyError, zstandard.ZstdError) as err:
        raise CorruptRecordingError(path, f"unreadable signals or metadata ({err})") from err
    if data.ndim != 2 or data.shape[1] != len(cols):
        raise CorruptRecordingError(path, f"signals have shape {data.shape}, columns {len(cols)}")
    return Episode(
        path=path,
        metadata=metadata,
        vehicle=vehicle,
        sensors=sensors,
        columns=tuple(c[0] for c in cols),
        units=tuple(c[1] for c in cols),
        data=data,
        compact=compact,
    )


def _check_data_section_crc(path: Path) -> None:
    """The data section's CRC-32 (everything before the DataEnd record) against the one DataEnd stores.

    The mcap reader checks chunk CRCs only; this covers attachments, metadata and every other record.
    """
    import zlib

    size = path.stat().st_size
    with open(path, "rb") as f:
        f.seek(size - 8 - 29)  # footer record: opcode, length, summary start, summary offset start, crc
        footer = f.read(29)
        if len(footer) != 29 or footer[0] != 0x02:
            raise CorruptRecordingError(path, "no MCAP footer (truncated?)")
        summary_start = struct.unpack_from("<Q", footer, 9)[0]
        data_end = (summary_start or size - 8 - 29) - 13  # DataEnd: opcode 0x0F, length 8, crc
        f.seek(data_end)
        record = f.read(13)
        if len(record) != 13 or record[0] != 0x0F:
            raise CorruptRecordingError(path, "no DataEnd record where the footer says the data section ends")
        stored = struct.unpack_from("<I", record, 9)[0]
        f.seek(0)
        crc, left = 0, data_end
        while left:
            block = f.read(min(left, 1 << 20))
            crc, left = zlib.crc32(block, crc), left - len(block)
    if stored and crc != stored:
        raise CorruptRecordingError(path, f"data section CRC mismatch (stored {stored:#010x}, computed {crc:#010x})")


def validate_file(path) -> int:
    """Check ``path`` completely: the data-section CRC (all records), every chunk's CRC while reading every
    message, the summary, and that the recording finished with status "complete"; returns the number of
    messages. Raises ``CorruptRecordingError`` when the file is not a complete and valid recording."""
    from mcap.exceptions import McapError
    from mcap.reader import make_reader

    path = Path(path)
    episode = read_episode(path)  # checks the data-section CRC
    if episode.metadata.get("status") != "complete":
        raise CorruptRecordingError(path, f"recording status is {episode.metadata.get('status')!r}")
    try:
        with open(path, "rb") as f:
            count = sum(1 for _ in make_reader(f, validate_crcs=True).iter_messages())
    except (McapError, ValueError, OSError, EOFError, zstandard.ZstdError) as err:
        raise CorruptRecordingError(path, f"corrupted message data ({type(err).__name__}: {err})") from err
    return count


def recording_files(folder) -> list[Path]:
    """The ``.mcap`` files under ``folder`` (recursively), sorted."""
    return sorted(Path(folder).rglob("*.mcap"))


def load_dataset(folder, where=None, validate: bool = True) -> list[Episode]:
    """Every recording under ``folder`` whose episode metadata matches ``where``: a dict of required
    values (e.g. ``{"surface": "ice"}``; a list or tuple value means any of them) or a callable on the
    metadata dict."""
    episodes = []
    for path in recording_files(folder):
        episode = read_episode(path, validate=validate)
        if _matches(episode.metadata, where):
            episodes.append(episode)
    return episodes


def _matches(metadata: dict, where) -> bool:
    if where is None:
        return True
    if callable(where):
        return bool(where(metadata))
    for key, wanted in where.items():
        value = metadata.get(key)
        if isinstance(wanted, list | tuple | set):
            if value not in wanted:
                return False
        elif value != wanted:
            return False
    return True


def stack(episodes: list[Episode], names) -> np.ndarray:
    """The columns ``names`` of all episodes, concatenated in time: (total samples, len(names))."""
    return np.concatenate([e.select(names) for e in episodes], axis=0) if episodes else np.zeros((0, len(names)))
