"""`McapWriter`: an MCAP file writer whose chunks are laid out from whole blocks in numpy.

A run's per-step messages have a constant length per topic (`protobuf_codec.RowCodec`), so the
Message records of a block are one structured numpy array (per step: one record per topic,
opcode, length, channel id, sequence, log and publish time, the message bytes) and the
MessageIndex records are computed from its offsets: no Python call per message. A chunk is
then compressed (lz4 frame), checksummed (CRC-32) and written in a few calls that release the
GIL on large buffers. foxglove-sdk 0.30's ``Channel.log``, one call per message, cost ~1.2 us
per message alone and ~3.0 us (0.6 us of its thread's CPU) with one busy Python thread beside
it, which it slowed to 27% of its speed: a GIL hand-over per message.

The rare records (header, schemas, channels, attachments, metadata, statistics, the indexes
and the summary) are the `mcap` package's own record classes. Layout (MCAP spec): magic,
header, then schemas and channels in the data section, attachments and metadata, one chunk
per `write_chunk` with its message indexes after it, and at `close` the data end, the summary
(schemas and channels repeated, statistics, chunk, attachment and metadata indexes, summary
offsets), the footer and the closing magic. Every `write_chunk` is followed by `flush`, so a
killed writer leaves a file whose records up to the last flushed chunk read linearly
(`mcap_read.read_run`, ``rerun mcap convert --recover``).
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Sequence
from pathlib import Path
from typing import BinaryIO

import lz4.frame
import numpy as np
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

MAGIC = b"\x89MCAP0\r\n"
_MESSAGE_HEAD = 2 + 4 + 8 + 8  # channel id, sequence, log time, publish time [bytes]
_RECORD_HEAD = 1 + 8  # opcode, record length [bytes]


class StepRecords:
    """Message records of consecutive steps, one message per channel per step, laid out as one
    numpy structured array (per step, the channels' records in the given order).

    Args:
        channels: (channel id, message length [bytes]) per channel, in record order.
    """

    def __init__(self, channels: Sequence[tuple[int, int]]) -> None:
        self.channels = tuple(channels)
        fields: list[tuple[str, str] | tuple[str, str, tuple[int]]] = []
        for j, (_, length) in enumerate(self.channels):
            fields += [
                (f"op{j}", "u1"), (f"len{j}", "<u8"), (f"ch{j}", "<u2"), (f"seq{j}", "<u4"),
                (f"log{j}", "<u8"), (f"pub{j}", "<u8"), (f"data{j}", "u1", (length,)),
            ]  # fmt: skip
        self.dtype = np.dtype(fields)  # packed: the records are contiguous
        self.step_bytes = self.dtype.itemsize
        """Bytes of one step's records."""
        self.record_offsets = tuple(
            int(self.dtype.fields[f"op{j}"][1])  # type: ignore[index]
            for j in range(len(self.channels))
        )
        """Offset of each channel's record within a step's records [bytes]."""
        self._buffers: dict[int, np.ndarray] = {}  # n -> records of n steps, reused

    def records(self, t_ns: np.ndarray, sequence: Sequence[int]) -> np.ndarray:
        """Records of ``len(t_ns)`` steps with every field but the message bytes filled in;
        ``data(records, j)`` is the (n, length) uint8 array to write channel j's messages into.

        The array is reused by the next call of the same length (a run has ~2: full blocks and
        the last one): fresh ~1 MB buffers cost more in page faults and cache misses than
        filling them, and the constant fields stay filled.

        Args:
            t_ns: (n,) int64 log (= publish) times [ns], >= 0.
            sequence: per channel, the sequence number of the first step's message.
        """
        n = len(t_ns)
        out = self._buffers.get(n)
        if out is None:
            out = np.zeros(n, self.dtype)
            for j, (channel_id, length) in enumerate(self.channels):
                out[f"op{j}"] = Opcode.MESSAGE
                out[f"len{j}"] = _MESSAGE_HEAD + length
                out[f"ch{j}"] = channel_id
            if len(self._buffers) >= 2:
                self._buffers.clear()
            self._buffers[n] = out
        steps = np.arange(n)
        for j in range(len(self.channels)):
            out[f"seq{j}"] = (sequence[j] + steps) & 0xFFFFFFFF
            out[f"log{j}"] = t_ns
            out[f"pub{j}"] = t_ns
        return out

    @staticmethod
    def data(records: np.ndarray, j: int) -> np.ndarray:
        """The (n, length) uint8 view of channel j's message bytes in `records`."""
        return records[f"data{j}"]


def message_record(channel_id: int, sequence: int, t_ns: int, data: bytes) -> bytes:
    """One Message record (log time = publish time = `t_ns` [ns])."""
    head = struct.pack(
        "<BQHIQQ", Opcode.MESSAGE, _MESSAGE_HEAD + len(data), channel_id, sequence, t_ns, t_ns
    )
    return head + data


class McapWriter:
    """Writes an MCAP file; see the module docstring for the layout.

    Args:
        path: output file.
        overwrite: replace an existing file (default: refuse with FileExistsError).
        library: the header's library string.
    """

    def __init__(self, path: str | Path, *, overwrite: bool = False, library: str) -> None:
        self.path = Path(path)
        self._f: BinaryIO | None = self.path.open("wb" if overwrite else "xb")
        self._schemas: list[Schema] = []
        self._channels: list[Channel] = []
        self._chunk_indexes: list[ChunkIndex] = []
        self._attachment_indexes: list[AttachmentIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._stats = Statistics(
            attachment_count=0, channel_count=0, channel_message_counts={}, chunk_count=0,
            message_count=0, message_end_time=0, message_start_time=0, metadata_count=0,
            schema_count=0,
        )  # fmt: skip
        self._f.write(MAGIC)
        self._write_record(Header(profile="", library=library))

    def _file(self) -> BinaryIO:
        if self._f is None:
            raise RuntimeError(f"{self.path}: McapWriter is closed")
        return self._f

    def _write_record(self, record: object) -> tuple[int, int]:
        """Write one `mcap.records` record; returns its (offset, length) [bytes]."""
        f = self._file()
        builder = RecordBuilder()
        record.write(builder)  # type: ignore[attr-defined]
        data = builder.end()
        offset = f.tell()
        f.write(data)
        return offset, len(data)

    def add_schema(self, name: str, encoding: str, data: bytes) -> int:
        """Write a Schema record; returns its id (1, 2, ...)."""
        schema = Schema(id=len(self._schemas) + 1, name=name, encoding=encoding, data=data)
        self._write_record(schema)
        self._schemas.append(schema)
        self._stats.schema_count += 1
        return schema.id

    def add_channel(self, topic: str, message_encoding: str, schema_id: int) -> int:
        """Write a Channel record; returns its id (1, 2, ...)."""
        channel = Channel(
            id=len(self._channels) + 1, topic=topic, message_encoding=message_encoding,
            schema_id=schema_id, metadata={},
        )  # fmt: skip
        self._write_record(channel)
        self._channels.append(channel)
        self._stats.channel_count += 1
        return channel.id

    def add_attachment(
        self, *, name: str, media_type: str, data: bytes, log_time: int, create_time: int
    ) -> None:
        """Write an Attachment record (with its CRC) and index it."""
        record = Attachment(
            create_time=create_time, log_time=log_time, name=name, media_type=media_type,
            data=data,
        )  # fmt: skip
        offset, length = self._write_record(record)
        self._attachment_indexes.append(
            AttachmentIndex(
                offset=offset, length=length, log_time=log_time, create_time=create_time,
                data_size=len(data), name=name, media_type=media_type,
            )
        )  # fmt: skip
        self._stats.attachment_count += 1

    def add_metadata(self, name: str, metadata: dict[str, str]) -> None:
        """Write a Metadata record and index it."""
        offset, length = self._write_record(Metadata(name=name, metadata=dict(metadata)))
        self._metadata_indexes.append(MetadataIndex(offset=offset, length=length, name=name))
        self._stats.metadata_count += 1

    def write_chunk(
        self,
        records: Sequence[bytes | memoryview],
        index: dict[int, tuple[np.ndarray, np.ndarray]],
    ) -> None:
        """Write one lz4 chunk of Message records and its MessageIndex records.

        Args:
            records: the chunk's Message records, concatenated in this order.
            index: channel id -> ((m,) log times [ns], (m,) offsets of its records within the
                concatenated `records` [bytes]); every message of the chunk, channels with
                none left out.
        """
        f = self._file()
        if not index:
            return
        data = b"".join(records)
        compressed = lz4.frame.compress(data)
        start = min(int(t.min()) for t, _ in index.values())
        end = max(int(t.max()) for t, _ in index.values())
        compression = b"lz4"
        body = 8 + 8 + 8 + 4 + 4 + len(compression) + 8 + len(compressed)
        chunk_offset = f.tell()
        f.write(
            struct.pack("<BQQQQI", Opcode.CHUNK, body, start, end, len(data), zlib.crc32(data))
            + struct.pack("<I", len(compression))
            + compression
            + struct.pack("<Q", len(compressed))
        )
        f.write(compressed)
        index_start = f.tell()
        offsets: dict[int, int] = {}
        for channel_id, (t, where) in index.items():
            entries = np.empty((len(t), 2), "<u8")
            entries[:, 0] = t
            entries[:, 1] = where
            offsets[channel_id] = f.tell()
            f.write(
                struct.pack("<BQHI", Opcode.MESSAGE_INDEX, 2 + 4 + entries.nbytes, channel_id,
                            entries.nbytes)
            )  # fmt: skip
            f.write(entries.tobytes())
            counts = self._stats.channel_message_counts
            counts[channel_id] = counts.get(channel_id, 0) + len(t)
            self._stats.message_count += len(t)
        self._chunk_indexes.append(
            ChunkIndex(
                message_start_time=start, message_end_time=end, chunk_start_offset=chunk_offset,
                chunk_length=_RECORD_HEAD + body, message_index_offsets=offsets,
                message_index_length=f.tell() - index_start, compression="lz4",
                compressed_size=len(compressed), uncompressed_size=len(data),
            )
        )  # fmt: skip
        stats = self._stats
        stats.message_start_time = start if stats.chunk_count == 0 else min(
            start, stats.message_start_time
        )  # fmt: skip
        stats.message_end_time = max(end, stats.message_end_time)
        stats.chunk_count += 1

    def flush(self) -> None:
        """Hand everything written so far to the OS (survives a kill of this process)."""
        self._file().flush()

    def close(self) -> None:
        """Write the data end, the summary, the footer and the closing magic; close the file."""
        f = self._file()
        self._write_record(DataEnd(data_section_crc=0))  # 0: not computed
        summary_start = f.tell()
        builder = RecordBuilder()
        groups: list[SummaryOffset] = []
        for opcode, records in (
            (Opcode.SCHEMA, self._schemas),
            (Opcode.CHANNEL, self._channels),
            (Opcode.STATISTICS, [self._stats]),
            (Opcode.CHUNK_INDEX, self._chunk_indexes),
            (Opcode.ATTACHMENT_INDEX, self._attachment_indexes),
            (Opcode.METADATA_INDEX, self._metadata_indexes),
        ):
            group_start = builder.count
            for record in records:
                record.write(builder)
            groups.append(
                SummaryOffset(
                    group_opcode=opcode,
                    group_start=summary_start + group_start,
                    group_length=builder.count - group_start,
                )
            )
        summary_offset_start = summary_start + builder.count
        for group in groups:
            group.write(builder)
        summary = builder.end()
        # CRC of the summary section through the footer's summary_offset_start (MCAP spec)
        crc = zlib.crc32(
            struct.pack("<BQQQ", Opcode.FOOTER, 8 + 8 + 4, summary_start, summary_offset_start),
            zlib.crc32(summary),
        )
        f.write(summary)
        self._write_record(
            Footer(
                summary_start=summary_start,
                summary_offset_start=summary_offset_start,
                summary_crc=crc,
            )
        )
        f.write(MAGIC)
        f.close()
        self._f = None

    def abandon(self) -> None:
        """Close the file as it is (no summary), e.g. after an error while opening."""
        if self._f is not None:
            self._f.close()
            self._f = None
