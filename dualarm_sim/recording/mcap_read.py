"""`read_run`: decode a run's MCAP (written by `McapSink`) back into arrays, header included.

The read is linear and never seeks, so it works on the file of a killed run (no summary, no
footer): every complete record up to the truncation point is used, and the per-step topics are
cut to the steps that all topics have. Per-step messages are decoded with the fixed-layout
numpy decoder when they match it, else with google.protobuf dynamic messages built from the
``FileDescriptorSet`` stored in the file; both are float64-exact.
"""

from __future__ import annotations

import io
import json
import struct
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any, Protocol

import numpy as np
from mcap.data_stream import ReadDataStream
from mcap.exceptions import EndOfFile, McapError
from mcap.opcode import Opcode
from mcap.records import Attachment, Channel, Chunk, Footer, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, get_chunk_data_stream

from .header import Block, RunHeader, TopicLayout
from .mcap_sink import (
    ATTACH_MJB,
    ATTACH_XML,
    FORMAT,
    META_CLOSE,
    META_LAYOUT,
    META_RUN,
    TF_TOPIC,
)
from .protobuf_codec import RowCodec
from .protobuf_schema import message_class_from_schema


@dataclass(frozen=True)
class RecordedRun:
    """A decoded run.

    Attributes:
        header: rebuilt from the file's metadata records and model attachments.
        t_ns: shape (n,), int64 simulation time of each step [ns].
        topics: topic -> shape (n, row_width) float64, exactly as appended.
        tf_t_ns: shape (k,), int64 pose sample times [ns].
        tf_pose: shape (k, n_bodies, 7): xyz [m], quaternion wxyz (MuJoCo), `body_names` order.
        recovered: True if the file was incomplete (killed run) and was read up to its last
            complete record; False for a cleanly closed file.
        status: the close status (``"ok"``, ``"error: ..."``), None if the run never closed.
        bytes_read: bytes of the file that were decoded (== file size unless recovered).
        bytes_total: file size [bytes].
    """

    header: RunHeader
    t_ns: np.ndarray
    topics: dict[str, np.ndarray]
    tf_t_ns: np.ndarray
    tf_pose: np.ndarray
    recovered: bool
    status: str | None
    bytes_read: int
    bytes_total: int

    @property
    def n_steps(self) -> int:
        """Number of recorded steps."""
        return int(self.t_ns.shape[0])

    @property
    def sim_time_s(self) -> float:
        """Simulation time of the last recorded step [s] (0 if none)."""
        return float(self.t_ns[-1]) * 1e-9 if self.n_steps else 0.0

    def field(self, topic: str, name: str) -> np.ndarray:
        """One field as shape (n,) (width 1) or (n, width) float64."""
        sl = self.header.field_slices(topic)
        if name not in sl:
            raise KeyError(f"{topic} has no field {name!r}; fields are: {list(sl)}")
        out = self.topics[topic][:, sl[name]]
        return out[:, 0] if out.shape[1] == 1 else out


class _StrictReader:
    """File wrapper that raises EndOfFile on a short read (a truncated record), and before a
    read past the end of the file (a killed writer's last chunk may still carry its
    placeholder length, ~2^64)."""

    def __init__(self, f: IO[bytes], size: int) -> None:
        self._f = f
        self._size = size

    def read(self, n: int = -1) -> bytes:
        if n is not None and n > self._size - self._f.tell():
            raise EndOfFile()
        data = self._f.read(n)
        if n is not None and n > 0 and len(data) < n:
            raise EndOfFile()
        return data


def _decode_rows(messages: list[bytes], layout: TopicLayout, schema: Schema | None) -> np.ndarray:
    codec = RowCodec(layout)
    rows = codec.decode_block(messages)
    if rows is not None:
        return rows
    if schema is None:
        raise ValueError("per-step messages are not in the fixed layout and have no schema")
    cls = message_class_from_schema(schema.name, schema.data)
    out = np.empty((len(messages), codec.width), np.float64)
    start = 0
    cols: list[tuple[str, slice, int]] = []
    for name, width in layout:
        cols.append((name, slice(start, start + width), width))
        start += width
    for i, raw in enumerate(messages):
        msg = cls.FromString(raw)
        for name, sl, width in cols:
            value = getattr(msg, name)
            if width == 1:
                out[i, sl.start] = value
            else:
                if len(value) != width:
                    raise ValueError(f"{schema.name}.{name}: {len(value)} values, expected {width}")
                out[i, sl] = list(value)
    return out


def _decode_tf(messages: list[bytes], schema: Schema, body_names: tuple[str, ...]) -> np.ndarray:
    cls = message_class_from_schema(schema.name, schema.data)
    index = {name: b for b, name in enumerate(body_names)}
    pose = np.full((len(messages), len(body_names), 7), np.nan)
    for i, raw in enumerate(messages):
        for tr in cls.FromString(raw).transforms:
            b = index.get(tr.child_frame_id)
            if b is None:
                continue
            p, q = tr.translation, tr.rotation
            pose[i, b] = (p.x, p.y, p.z, q.w, q.x, q.y, q.z)
    return pose


def read_run(path: str | Path, *, recover: bool = True) -> RecordedRun:
    """Decode a run's MCAP.

    Args:
        path: the ``.mcap`` file written by `McapSink`.
        recover: accept an incomplete file (killed run) and return what it holds; if False an
            incomplete file raises ValueError.

    Returns:
        The `RecordedRun`; ``recovered`` tells whether the file was incomplete.
    """
    path = Path(path)
    total = path.stat().st_size
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    payloads: dict[int, list[bytes]] = {}
    times: dict[int, list[int]] = {}
    metadata: dict[str, dict[str, str]] = {}
    attachments: dict[str, bytes] = {}
    complete = False
    with path.open("rb") as f:
        reader = StreamReader(_StrictReader(f, total), record_size_limit=None)  # type: ignore[arg-type]
        try:
            for record in reader.records:
                if isinstance(record, Message):
                    payloads.setdefault(record.channel_id, []).append(record.data)
                    times.setdefault(record.channel_id, []).append(record.log_time)
                elif isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    channels[record.id] = record
                elif isinstance(record, Metadata):
                    metadata[record.name] = dict(record.metadata)
                elif isinstance(record, Attachment):
                    attachments[record.name] = bytes(record.data)
                elif isinstance(record, Footer):
                    complete = True
        except (McapError, struct.error, ValueError, RuntimeError) as exc:
            if not recover:
                raise ValueError(
                    f"{path} is incomplete ({type(exc).__name__}); pass recover=True"
                ) from exc
    bytes_read = total if complete else _scan_records(path)
    if META_LAYOUT not in metadata:
        raise ValueError(f"{path}: no '{META_LAYOUT}' metadata record; not a dualarm_sim run")
    header = _header_from_records(metadata, attachments)
    by_topic = {ch.topic: cid for cid, ch in channels.items()}

    per_topic: dict[str, tuple[np.ndarray, list[bytes]]] = {}
    for topic in header.topics:
        cid = by_topic.get(topic)
        t = np.asarray(times.get(cid, []), np.int64) if cid is not None else np.empty(0, np.int64)
        msgs = payloads.get(cid, []) if cid is not None else []
        order = np.argsort(t, kind="stable")
        per_topic[topic] = (t[order], [msgs[i] for i in order])
    n = min((len(t) for t, _ in per_topic.values()), default=0)
    t_ns = next(iter(per_topic.values()))[0][:n] if per_topic else np.empty(0, np.int64)
    topics: dict[str, np.ndarray] = {}
    for topic, (t, msgs) in per_topic.items():
        if not np.array_equal(t[:n], t_ns):
            raise ValueError(f"{path}: {topic} timestamps differ from the other topics")
        cid = by_topic.get(topic)
        schema = schemas.get(channels[cid].schema_id) if cid is not None else None
        topics[topic] = _decode_rows(msgs[:n], header.topics[topic], schema)

    tf_t = np.empty(0, np.int64)
    tf_pose = np.empty((0, len(header.body_names), 7))
    cid = by_topic.get(TF_TOPIC)
    if cid is not None and payloads.get(cid):
        tf_t = np.asarray(times[cid], np.int64)
        order = np.argsort(tf_t, kind="stable")
        tf_t = tf_t[order]
        tf_pose = _decode_tf(
            [payloads[cid][i] for i in order], schemas[channels[cid].schema_id], header.body_names
        )
    if not complete:  # poses after the last complete step belong to a lost block
        keep = tf_t <= t_ns[-1] if n else np.zeros(len(tf_t), bool)
        tf_t, tf_pose = tf_t[keep], tf_pose[keep]
    close = metadata.get(META_CLOSE)
    return RecordedRun(
        header=header,
        t_ns=t_ns.copy(),
        topics=topics,
        tf_t_ns=tf_t,
        tf_pose=tf_pose,
        recovered=not complete,
        status=close.get("status") if close else None,
        bytes_read=bytes_read,
        bytes_total=total,
    )


def _scan_records(path: Path) -> int:
    """Offset after the last complete top-level record of an incomplete MCAP [bytes]."""
    with path.open("rb") as f:
        data = f.read()
    pos = 8  # magic
    while pos + 9 <= len(data):
        (length,) = struct.unpack_from("<Q", data, pos + 1)
        end = pos + 9 + length
        if end > len(data):
            break
        pos = end
    return min(pos, len(data))


def _header_from_records(
    metadata: dict[str, dict[str, str]], attachments: dict[str, bytes]
) -> RunHeader:
    layout = metadata[META_LAYOUT]
    if layout.get("format") != FORMAT:
        raise ValueError(f"unsupported recording format {layout.get('format')!r}; want {FORMAT}")
    topics_json: list[Any] = json.loads(layout["topics"])
    topics = {t: tuple((str(n), int(w)) for n, w in fields) for t, fields in topics_json}
    if ATTACH_XML not in attachments:
        raise ValueError(f"no '{ATTACH_XML}' attachment: cannot rebuild the header")
    run_meta = metadata.get(META_RUN, {})
    order = json.loads(layout.get("metadata_keys", "[]"))
    run_meta = {k: run_meta[k] for k in order if k in run_meta} | run_meta
    return RunHeader(
        run_name=layout["run_name"],
        metadata=run_meta,
        model_xml=attachments[ATTACH_XML].decode(),
        model_mjb=attachments.get(ATTACH_MJB, b""),
        topics=topics,
        body_names=tuple(json.loads(layout["body_names"])),
    )


class BlockConsumer(Protocol):
    """What `stream_run` feeds: the `Sink` protocol's first two calls."""

    def open(self, header: RunHeader) -> None: ...

    def write_block(self, block: Block) -> None: ...


class _NotARun(ValueError):
    """A file `stream_run` refuses (not a truncation to recover from)."""


class _ConsumerFailed(Exception):
    """The consumer's own error (its ``__cause__``), never taken for a killed run's tail."""


def stream_run(
    path: str | Path, consumer: BlockConsumer, *, block_rows: int = 4096
) -> tuple[bool, str | None]:
    """Stream a run's MCAP into `consumer` in blocks of `block_rows` rows, in bounded memory
    (the rows `read_run` returns, without holding them: one chunk and one block at a time).

    The header is rebuilt from the metadata records and attachments (`McapSink` writes them
    before any message) and handed to ``consumer.open`` before the first block. As in
    `read_run`, an incomplete file (a killed run) is read up to its last complete record and
    cut to the rows every topic has; body poses (/tf) are not fed (blocks carry none).

    Returns:
        (recovered: the file was incomplete, close status or None if the run never closed).

    Raises:
        ValueError: not a dualarm_sim run, or per-step messages out of time order; and
        whatever the consumer raises, as it raised it.
    """
    path = Path(path)
    total = path.stat().st_size
    schemas: dict[int, Schema] = {}
    metadata: dict[str, dict[str, str]] = {}
    attachments: dict[str, bytes] = {}
    topic_of: dict[int, str] = {}  # channel id -> per-step topic
    schema_of: dict[str, int] = {}
    pending: dict[str, tuple[list[int], list[bytes]]] = {}
    header: list[RunHeader] = []  # the header, once opened
    last_t = -(2**63)
    complete = False

    names: list[str] = []

    def layout_topics() -> list[str]:
        if not names:
            if META_LAYOUT not in metadata:
                raise _NotARun(f"{path}: no '{META_LAYOUT}' metadata record; not a dualarm_sim run")
            names.extend(str(t) for t, _ in json.loads(metadata[META_LAYOUT]["topics"]))
        return names

    def flush(n: int) -> None:
        nonlocal last_t
        if not header:
            header.append(_header_from_records(metadata, attachments))
            consumer.open(header[0])
        h = header[0]
        if n == 0:
            return
        first = next(iter(h.topics))
        t_ns = np.asarray(pending[first][0][:n], np.int64)
        if n and (t_ns[0] <= last_t or np.any(np.diff(t_ns) <= 0)):
            raise _NotARun(f"{path}: per-step messages are not in time order")
        topics: dict[str, np.ndarray] = {}
        for topic, layout in h.topics.items():
            times, msgs = pending[topic]
            if not np.array_equal(np.asarray(times[:n], np.int64), t_ns):
                raise _NotARun(f"{path}: {topic} timestamps differ from the other topics")
            topics[topic] = _decode_rows(msgs[:n], layout, schemas.get(schema_of[topic]))
            del times[:n], msgs[:n]
        last_t = int(t_ns[-1]) if n else last_t
        pose = np.empty((0, len(h.body_names), 7))
        try:
            consumer.write_block(Block(t_ns, topics, np.empty(0, np.int64), pose))
        except Exception as exc:
            raise _ConsumerFailed() from exc

    def ready() -> int:
        """Rows every per-step topic has (0 until all their channels are known)."""
        names = layout_topics()
        if any(t not in pending for t in names):
            return 0
        return min(len(pending[t][0]) for t in names)

    def on_messages(channel_id: int, log_times: list[int], payloads: list[bytes]) -> None:
        topic = topic_of.get(channel_id)
        if topic is None:
            return  # /tf, /scene
        times, msgs = pending[topic]
        times += log_times
        msgs += payloads
        if len(times) >= block_rows and (n := ready()) >= block_rows:
            flush(n)

    def on_record(record: Any) -> None:
        nonlocal complete
        if isinstance(record, Channel):
            if META_LAYOUT not in metadata or record.topic in layout_topics():
                topic_of[record.id] = record.topic
                schema_of[record.topic] = record.schema_id
                pending.setdefault(record.topic, ([], []))
        elif isinstance(record, Schema):
            schemas[record.id] = record
        elif isinstance(record, Metadata):
            metadata[record.name] = dict(record.metadata)
        elif isinstance(record, Attachment) and not header:
            attachments[record.name] = bytes(record.data)
        elif isinstance(record, Footer):
            complete = True

    with path.open("rb") as f:
        try:
            for record in _top_level_records(f, total):
                if isinstance(record, Chunk):  # the bulk: its messages sliced out here, fast
                    records, messages = _chunk_contents(record)
                    for item in records:  # channels come before their messages
                        on_record(item)
                    for channel_id, (times, payloads) in messages.items():
                        on_messages(channel_id, times, payloads)
                elif isinstance(record, Message):
                    on_messages(record.channel_id, [record.log_time], [record.data])
                else:
                    on_record(record)
        except _NotARun:
            raise
        except _ConsumerFailed as failed:
            raise failed.__cause__ from None  # type: ignore[misc]
        except (McapError, struct.error, ValueError, RuntimeError):
            pass  # a truncated record: the file of a killed run, read up to here
    for topic in layout_topics():
        pending.setdefault(topic, ([], []))
        schema_of.setdefault(topic, -1)
    try:
        flush(ready())
    except _ConsumerFailed as failed:
        raise failed.__cause__ from None  # type: ignore[misc]
    close = metadata.get(META_CLOSE)
    return not complete, close.get("status") if close else None


MAGIC = b"\x89MCAP0\r\n"  # the first (and last) 8 bytes of an MCAP file
_MESSAGE_HEAD = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time
_SIZE = struct.Struct("<Q")  # a record's length
_PARSED: dict[int, Any] = {
    Opcode.HEADER: Header, Opcode.FOOTER: Footer, Opcode.SCHEMA: Schema,
    Opcode.CHANNEL: Channel, Opcode.CHUNK: Chunk, Opcode.ATTACHMENT: Attachment,
    Opcode.METADATA: Metadata,
}  # fmt: skip
"""Top-level records `stream_run` uses; the others (indexes, statistics) are skipped unread."""


def _top_level_records(f: IO[bytes], total: int) -> Iterator[Any]:
    """The top-level records of an MCAP file up to its footer, or up to the last complete one
    (a killed writer's file: a record that reaches past the end of the file ends the walk).

    Messages come back as `Message`, the rest as the mcap library's records; message indexes
    (one per chunk, ~1 us per message to parse) and the summary's indexes are skipped."""
    if f.read(len(MAGIC)) != MAGIC:
        raise _NotARun(f"{getattr(f, 'name', 'file')}: no MCAP magic at its start")
    while True:
        head = f.read(9)
        if len(head) < 9:
            return
        opcode = head[0]
        (length,) = struct.unpack_from("<Q", head, 1)
        if length > total - f.tell():
            return  # incomplete: a kill
        if opcode == Opcode.MESSAGE:
            yield Message.read(ReadDataStream(io.BytesIO(f.read(length))), length)
            continue
        cls = _PARSED.get(opcode)
        if cls is None:
            f.seek(length, io.SEEK_CUR)
            continue
        record = cls.read(ReadDataStream(io.BytesIO(f.read(length))))
        yield record
        if cls is Footer:
            return


def _chunk_contents(
    chunk: Chunk,
) -> tuple[list[Channel | Schema], dict[int, tuple[list[int], list[bytes]]]]:
    """A chunk's channel and schema records, and its messages per channel id: (log times [ns],
    payloads), in file order. The mcap library's own chunk walk builds a Message object per
    message (~20 us each, most of a read); this slices the decompressed bytes directly."""
    stream, length = get_chunk_data_stream(chunk)
    data = stream.read(length)
    view = memoryview(data)
    records: list[Channel | Schema] = []
    messages: dict[int, tuple[list[int], list[bytes]]] = {}
    pos, unpack_head, unpack_size = 0, _MESSAGE_HEAD.unpack_from, _SIZE.unpack_from
    head = _MESSAGE_HEAD.size
    message, channel, schema = int(Opcode.MESSAGE), int(Opcode.CHANNEL), int(Opcode.SCHEMA)
    while pos + 9 <= length:
        opcode = data[pos]
        (size,) = unpack_size(data, pos + 1)
        start, end = pos + 9, pos + 9 + size
        if opcode == message:
            channel_id, _, log_time, _ = unpack_head(data, start)
            entry = messages.get(channel_id)
            if entry is None:
                entry = messages[channel_id] = ([], [])
            entry[0].append(log_time)
            entry[1].append(bytes(view[start + head : end]))
        elif opcode in (channel, schema):
            inner = ReadDataStream(io.BytesIO(data[start:end]))
            records.append(Channel.read(inner) if opcode == channel else Schema.read(inner))
        pos = end
    return records, messages
