"""Vectorised protobuf wire encoding for whole blocks (the expensive part of writing MCAP).

Both encoders always emit every field, so every message of a given layout has the same byte
length and the same tag bytes at the same offsets: a block is encoded by filling a
``(n, message_length)`` uint8 array with a constant template and scattering the float64 bytes
into their columns, then slicing it into ``n`` messages. Emitting explicit zeros is valid proto3
(decoders accept it); the decoded values are bit-identical to the input, NaN and -0.0 included.

- `RowCodec`: one per-step topic message (``double`` / packed ``repeated double`` fields, see
  `protobuf_schema`), encode and decode of whole blocks.
- `FrameTransformsEncoder`: ``foxglove.FrameTransforms`` for the body poses (parent ``world``,
  child = body name, quaternion converted from MuJoCo wxyz to xyzw here).
"""

from __future__ import annotations

import functools
from collections.abc import Sequence

import numpy as np

from .header import TopicLayout

_WIRE_I64 = 1
_WIRE_LEN = 2
_WIRE_VARINT = 0


def varint(value: int) -> bytes:
    """Protobuf base-128 varint of a non-negative int."""
    if value < 0:
        raise ValueError("varint of a negative value")
    out = bytearray()
    while True:
        byte = value & 0x7F
        value >>= 7
        if value:
            out.append(byte | 0x80)
        else:
            out.append(byte)
            return bytes(out)


def _tag(number: int, wire_type: int) -> bytes:
    return varint((number << 3) | wire_type)


def _split(data: bytes, n: int, length: int) -> list[bytes]:
    return [data[i : i + length] for i in range(0, n * length, length)]


class RowCodec:
    """Encoder/decoder of one per-step topic; field ``i`` of the layout is field number ``i+1``.

    Args:
        layout: the topic's ``((field, width), ...)``.
    """

    def __init__(self, layout: TopicLayout) -> None:
        self.layout = layout
        self.width = sum(w for _, w in layout)
        template = bytearray()
        float_cols: list[np.ndarray] = []
        for number, (_, width) in enumerate(layout, start=1):
            if width == 1:
                template += _tag(number, _WIRE_I64)
            else:
                template += _tag(number, _WIRE_LEN) + varint(8 * width)
            float_cols.append(np.arange(len(template), len(template) + 8 * width))
            template += bytes(8 * width)
        self.message_length = len(template)
        """Bytes per encoded message (constant for the layout)."""
        self._template = np.frombuffer(bytes(template), np.uint8)
        self._float_cols = np.concatenate(float_cols)
        const = np.ones(self.message_length, bool)
        const[self._float_cols] = False
        self._const_cols = np.flatnonzero(const)
        self._const_bytes = self._template[self._const_cols]
        # contiguous (message_offset, row_offset, n_bytes) segments: slices beat fancy indexing
        segs: list[tuple[int, int, int]] = []
        row_off = 0
        for cols in float_cols:
            segs.append((int(cols[0]), row_off, len(cols)))
            row_off += len(cols)
        self._segments = tuple(segs)

    def encode_block(self, rows: np.ndarray) -> list[bytes]:
        """Encode shape (n, width) float64 rows into n serialized messages."""
        out = np.empty((len(rows), self.message_length), np.uint8)
        self.encode_into(rows, out)
        return _split(out.tobytes(), len(rows), self.message_length)

    def encode_into(self, rows: np.ndarray, out: np.ndarray) -> None:
        """Encode shape (n, width) float64 rows into `out`, a (n, message_length) uint8 array
        (or view, e.g. the message field of `mcap_writer.StepRecords`): row i's message is
        ``out[i]``."""
        if rows.ndim != 2 or rows.shape[1] != self.width:
            raise ValueError(f"rows shape {rows.shape}, expected (n, {self.width})")
        n = rows.shape[0]
        if out.shape != (n, self.message_length):
            raise ValueError(f"out shape {out.shape}, expected {(n, self.message_length)}")
        raw = np.ascontiguousarray(rows, dtype="<f8").view(np.uint8).reshape(n, 8 * self.width)
        out[:] = self._template
        for msg_off, row_off, nbytes in self._segments:
            out[:, msg_off : msg_off + nbytes] = raw[:, row_off : row_off + nbytes]

    def decode_block(self, messages: Sequence[bytes]) -> np.ndarray | None:
        """Decode messages written by `encode_block` into shape (n, width) float64.

        Returns None if any message is not in this fixed layout (e.g. written by another
        encoder that omits zero fields); use a protobuf decoder then.
        """
        n = len(messages)
        if n == 0:
            return np.empty((0, self.width), np.float64)
        if any(len(m) != self.message_length for m in messages):
            return None
        buf = np.frombuffer(b"".join(messages), np.uint8).reshape(n, self.message_length)
        if not np.array_equal(
            buf[:, self._const_cols],
            np.broadcast_to(self._const_bytes, (n, len(self._const_bytes))),
        ):
            return None
        raw = np.ascontiguousarray(buf[:, self._float_cols])
        return raw.view("<f8").reshape(n, self.width).astype(np.float64, copy=False)


@functools.lru_cache(maxsize=4096)
def _timestamp_field(number: int, value: int) -> bytes:
    """One varint field of a Timestamp (empty for 0). Cached: at a fixed pose rate a run has
    one seconds value per second and a handful of distinct nanos values."""
    return _tag(number, _WIRE_VARINT) + varint(value) if value else b""


def _timestamp_bytes(t_ns: int) -> bytes:
    """google.protobuf.Timestamp body for `t_ns` >= 0 (zero fields omitted, as protobuf does)."""
    seconds, nanos = divmod(int(t_ns), 1_000_000_000)
    return _timestamp_field(1, seconds) + _timestamp_field(2, nanos)


class FrameTransformsEncoder:
    """Encodes ``foxglove.FrameTransforms`` messages for a fixed list of bodies.

    Each message holds one ``FrameTransform`` per body: timestamp = the sample's simulation
    time, parent ``world`` (or `parent_frame`), child = body name, translation [m], rotation as
    quaternion x, y, z, w.

    Args:
        body_names: child frame ids, in the order of the pose rows.
        parent_frame: parent frame id of every transform.
    """

    def __init__(self, body_names: Sequence[str], *, parent_frame: str = "world") -> None:
        self.body_names = tuple(body_names)
        self.parent_frame = parent_frame
        self._templates: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}

    def _template(self, ts_len: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(template bytes, timestamp columns, float columns) for a timestamp body length."""
        cached = self._templates.get(ts_len)
        if cached is not None:
            return cached
        msg = bytearray()
        ts_cols: list[np.ndarray] = []
        float_cols: list[np.ndarray] = []
        parent = self.parent_frame.encode()
        vec3_len = 3 * 9
        quat_len = 4 * 9
        for name in self.body_names:
            child = name.encode()
            body = bytearray()
            rel_ts = len(_tag(1, _WIRE_LEN) + varint(ts_len))
            body += _tag(1, _WIRE_LEN) + varint(ts_len) + bytes(ts_len)
            body += _tag(2, _WIRE_LEN) + varint(len(parent)) + parent
            body += _tag(3, _WIRE_LEN) + varint(len(child)) + child
            body += _tag(4, _WIRE_LEN) + varint(vec3_len)
            rel_floats: list[int] = []
            for number in (1, 2, 3):
                body += _tag(number, _WIRE_I64)
                rel_floats.append(len(body))
                body += bytes(8)
            body += _tag(5, _WIRE_LEN) + varint(quat_len)
            for number in (1, 2, 3, 4):
                body += _tag(number, _WIRE_I64)
                rel_floats.append(len(body))
                body += bytes(8)
            head = _tag(1, _WIRE_LEN) + varint(len(body))
            base = len(msg) + len(head)
            ts_cols.append(base + rel_ts + np.arange(ts_len))
            float_cols.append((base + np.array(rel_floats))[:, None] + np.arange(8))
            msg += head + body
        template = np.frombuffer(bytes(msg), np.uint8)
        cached = (
            template,
            np.concatenate(ts_cols) if ts_cols else np.empty(0, np.intp),
            np.concatenate(float_cols).ravel() if float_cols else np.empty(0, np.intp),
        )
        self._templates[ts_len] = cached
        return cached

    def encode_block(self, t_ns: np.ndarray, pose: np.ndarray) -> list[bytes]:
        """Encode k pose samples.

        Args:
            t_ns: shape (k,) int64 simulation times [ns], >= 0.
            pose: shape (k, n_bodies, 7): xyz [m], quaternion wxyz (MuJoCo).

        Returns:
            k serialized ``foxglove.FrameTransforms`` messages.
        """
        k = len(t_ns)
        n_bodies = len(self.body_names)
        if pose.shape != (k, n_bodies, 7):
            raise ValueError(f"pose shape {pose.shape}, expected {(k, n_bodies, 7)}")
        # xyz, then quaternion reordered from MuJoCo (w, x, y, z) to (x, y, z, w)
        values = np.ascontiguousarray(pose[:, :, [0, 1, 2, 4, 5, 6, 3]], dtype="<f8")
        raw = values.view(np.uint8).reshape(k, n_bodies * 56)
        ts = [_timestamp_bytes(t) for t in t_ns.tolist()]
        out: list[bytes | None] = [None] * k
        by_len: dict[int, list[int]] = {}
        for i, b in enumerate(ts):
            by_len.setdefault(len(b), []).append(i)
        for ts_len, idx in by_len.items():
            template, ts_cols, float_cols = self._template(ts_len)
            m = len(idx)
            buf = np.empty((m, len(template)), np.uint8)
            buf[:] = template
            if ts_len:
                ts_arr = np.frombuffer(b"".join(ts[i] for i in idx), np.uint8).reshape(m, ts_len)
                buf[:, ts_cols] = np.tile(ts_arr, (1, n_bodies))
            buf[:, float_cols] = raw[idx]
            for j, msg in zip(idx, _split(buf.tobytes(), m, len(template)), strict=True):
                out[j] = msg
        return out  # type: ignore[return-value]
