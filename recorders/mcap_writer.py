"""An MCAP writer whose per-message cost is one struct pack: the recorder writes 6 messages per 100 Hz step.

``ChunkedWriter`` writes the same bytes as ``mcap.writer.Writer(output, compression=ZSTD,
enable_data_crcs=True)`` with its other defaults (1 MiB chunks, every index, repeated schemas and channels,
statistics, summary offsets, CRCs) for the calls the recorder makes; ``tests/test_recorders.py`` checks the
identity byte for byte on recorded episodes and across chunk boundaries, so a change of either writer shows.
Only the message path is our own: mcap's ``add_message`` builds a record object and writes it field by field
(about 10 us a message on the 2-core bench VM, more than the rest of a recording's step), here a message is
one header pack appended to the open chunk. Every other record is mcap's own class (``mcap.records``) and
written by mcap's ``RecordBuilder``, in the order ``Writer`` writes them.
"""

from __future__ import annotations

import struct
import zlib

import zstandard
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    MessageIndex,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)
from mcap.writer import MCAP0_MAGIC

CHUNK_SIZE = 1024 * 1024  # a chunk is closed once its uncompressed records pass this [bytes] (mcap's default)
# Message record: opcode, record length, channel id, sequence, log time, publish time (MCAP spec, "Message").
_MESSAGE_HEADER = struct.Struct("<BQHIQQ")
_MESSAGE_FIELDS = 2 + 4 + 8 + 8  # bytes of the record after its length, before the data


class ChunkedWriter:
    """Writes one MCAP file to the binary stream ``output`` (not closed by ``finish``).

    Args:
        output: a writable binary stream.
        chunk_size: uncompressed bytes of records after which a chunk is written (zstd-compressed).
    """

    def __init__(self, output, chunk_size: int = CHUNK_SIZE):
        self._stream = output
        self._chunk_size = chunk_size
        self._records = RecordBuilder()  # records outside chunks, written on each _flush
        self._crc = 0  # of the data section (everything before DataEnd)
        self._schemas: list[Schema] = []
        self._channels: list[Channel] = []
        self._chunk_indexes: list[ChunkIndex] = []
        self._attachment_indexes: list[AttachmentIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._message_counts: dict[int, int] = {}  # per channel, in order of their first message
        self._message_count = 0
        self._attachment_count = self._metadata_count = self._chunk_count = 0
        self._start_time = self._end_time = 0
        self._new_chunk()

    # ---------------------------------------------------------------- chunk in progress
    def _new_chunk(self) -> None:
        self._chunk: list[bytes] = []  # the records of the open chunk
        self._chunk_bytes = 0
        self._chunk_indices: dict[int, list[tuple[int, int]]] = {}  # channel -> (log time, offset in chunk)
        self._chunk_messages = 0
        self._chunk_start = self._chunk_end = 0

    def _add_to_chunk(self, record) -> None:
        """A schema or channel record into the open chunk (as ``Writer`` does when chunking)."""
        builder = RecordBuilder()
        record.write(builder)
        data = builder.end()
        self._chunk.append(data)
        self._chunk_bytes += len(data)
        self._maybe_finish_chunk()

    def _maybe_finish_chunk(self) -> None:
        if self._chunk_bytes > self._chunk_size:
            self._finish_chunk()

    def _finish_chunk(self) -> None:
        if self._chunk_messages == 0:
            return
        # The file's message time range is that of its chunks (every message is in one).
        first = self._chunk_count == 0
        self._start_time = self._chunk_start if first else min(self._start_time, self._chunk_start)
        self._end_time = max(self._end_time, self._chunk_end)
        self._chunk_count += 1
        data = b"".join(self._chunk)
        compressed = zstandard.compress(data)
        chunk = Chunk(
            compression="zstd",
            data=compressed,
            message_start_time=self._chunk_start,
            message_end_time=self._chunk_end,
            uncompressed_crc=zlib.crc32(data),
            uncompressed_size=len(data),
        )
        self._flush()
        chunk_offset = self._stream.tell()
        chunk.write(self._records)
        index = ChunkIndex(
            message_start_time=chunk.message_start_time,
            message_end_time=chunk.message_end_time,
            chunk_start_offset=chunk_offset,
            chunk_length=self._records.count,
            message_index_offsets={},
            message_index_length=0,
            compression="zstd",
            compressed_size=len(compressed),
            uncompressed_size=len(data),
        )
        self._flush()
        indexes_offset = self._stream.tell()
        for channel_id, records in self._chunk_indices.items():
            index.message_index_offsets[channel_id] = indexes_offset + self._records.count
            MessageIndex(channel_id=channel_id, records=records).write(self._records)
        index.message_index_length = self._records.count
        self._flush()
        self._chunk_indexes.append(index)
        self._new_chunk()

    def _flush(self) -> None:
        data = self._records.end()
        self._crc = zlib.crc32(data, self._crc)
        self._stream.write(data)

    # ---------------------------------------------------------------- the Writer calls the recorder makes
    def start(self, profile: str = "", library: str = "") -> None:
        """The magic and the header record."""
        self._stream.write(MCAP0_MAGIC)
        self._crc = zlib.crc32(MCAP0_MAGIC, self._crc)
        Header(profile, library).write(self._records)
        self._flush()

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        """A schema; returns its id (1, 2, ...)."""
        schema = Schema(id=len(self._schemas) + 1, data=data, encoding=encoding, name=name)
        self._schemas.append(schema)
        self._add_to_chunk(schema)
        return schema.id

    def register_channel(self, topic: str, message_encoding: str, schema_id: int) -> int:
        """A channel without metadata; returns its id (1, 2, ...)."""
        channel = Channel(
            id=len(self._channels) + 1, topic=topic, message_encoding=message_encoding, schema_id=schema_id, metadata={}
        )
        self._channels.append(channel)
        self._add_to_chunk(channel)
        return channel.id

    def add_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int, sequence: int = 0) -> None:
        """One message (times in ns) into the open chunk."""
        self._message_counts[channel_id] = self._message_counts.get(channel_id, 0) + 1
        self._message_count += 1
        if self._chunk_messages == 0:
            self._chunk_start = log_time
        elif log_time < self._chunk_start:
            self._chunk_start = log_time
        if log_time > self._chunk_end:
            self._chunk_end = log_time
        offsets = self._chunk_indices.get(channel_id)
        if offsets is None:
            offsets = self._chunk_indices[channel_id] = []
        offsets.append((log_time, self._chunk_bytes))
        self._chunk_messages += 1
        size = len(data)
        self._chunk.append(
            _MESSAGE_HEADER.pack(Opcode.MESSAGE, _MESSAGE_FIELDS + size, channel_id, sequence, log_time, publish_time)
        )
        self._chunk.append(data)
        self._chunk_bytes += 9 + _MESSAGE_FIELDS + size
        if self._chunk_bytes > self._chunk_size:
            self._finish_chunk()

    def add_attachment(self, create_time: int, log_time: int, name: str, media_type: str, data: bytes) -> None:
        """An attachment (outside the chunks; the open chunk stays open, as in ``Writer``)."""
        self._flush()
        offset = self._stream.tell()
        self._attachment_count += 1
        attachment = Attachment(create_time=create_time, log_time=log_time, name=name, media_type=media_type, data=data)
        attachment.write(self._records)
        self._attachment_indexes.append(
            AttachmentIndex(
                offset=offset,
                length=self._records.count,
                create_time=create_time,
                log_time=log_time,
                data_size=len(data),
                name=name,
                media_type=media_type,
            )
        )
        self._flush()

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        """A metadata record of string keys and values."""
        self._flush()
        offset = self._stream.tell()
        self._metadata_count += 1
        Metadata(name=name, metadata=data).write(self._records)
        self._metadata_indexes.append(MetadataIndex(offset=offset, length=self._records.count, name=name))
        self._flush()

    def finish(self) -> None:
        """The last chunk, DataEnd, the summary section, the footer and the closing magic."""
        self._finish_chunk()
        DataEnd(self._crc).write(self._records)
        self._flush()
        summary_start = self._stream.tell()
        summary = RecordBuilder()
        offsets: list[SummaryOffset] = []
        statistics = Statistics(
            attachment_count=self._attachment_count,
            channel_count=len(self._channels),
            channel_message_counts=self._message_counts,
            chunk_count=self._chunk_count,
            message_count=self._message_count,
            metadata_count=self._metadata_count,
            message_start_time=self._start_time,
            message_end_time=self._end_time,
            schema_count=len(self._schemas),
        )
        for opcode, records in (
            (Opcode.SCHEMA, self._schemas),
            (Opcode.CHANNEL, self._channels),
            (Opcode.STATISTICS, [statistics]),
            (Opcode.CHUNK_INDEX, self._chunk_indexes),
            (Opcode.ATTACHMENT_INDEX, self._attachment_indexes),
            (Opcode.METADATA_INDEX, self._metadata_indexes),
        ):
            group_start = summary.count
            for record in records:
                record.write(summary)
            offsets.append(
                SummaryOffset(
                    group_opcode=opcode,
                    group_start=summary_start + group_start,
                    group_length=summary.count - group_start,
                )
            )
        offsets_start = summary_start + summary.count
        for offset in offsets:
            offset.write(summary)
        data = summary.end()
        start = summary_start if data else 0
        crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 8 + 8 + 4, start, offsets_start), zlib.crc32(data))
        self._stream.write(data)
        Footer(summary_start=start, summary_offset_start=offsets_start, summary_crc=crc).write(self._records)
        self._flush()
        self._stream.write(MCAP0_MAGIC)
