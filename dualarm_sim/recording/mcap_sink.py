"""`McapSink`: the run's source of truth, a self-contained MCAP file.

Contents (all timestamps are integer nanoseconds of simulation time, log_time = publish_time):

- one channel per header topic, protobuf schema generated from the layout
  (`protobuf_schema`), one message per physics step;
- ``/tf``: ``foxglove.FrameTransforms`` at the recorder's pose rate (parent ``world``, child =
  body name, quaternion x, y, z, w);
- ``/scene``: one ``foxglove.SceneUpdate`` at t = 0 with every drawable geom in its body's frame
  (``frame_locked``; a capsule is a cylinder plus two spheres, Foxglove has no capsule);
- attachments ``model.xml`` (MJCF text) and ``model.mjb`` (binary model);
- metadata ``dualarm_run`` (`RunHeader.metadata` verbatim), ``dualarm_layout`` (run name, topic
  layouts and body names as JSON, so a reader needs nothing else) and, at a clean close,
  ``dualarm_close`` (status; ``n_rows``, the per-step messages per topic; ``n_steps`` =
  n_rows - 1, the physics steps: the runner records the states t_0 .. t_N of N steps, so this
  agrees with summary.json's ``steps``).

Written with `mcap_writer.McapWriter`: each block is one lz4 chunk whose Message records are
laid out in numpy (no Python call per message, where foxglove-sdk's ``log`` took ~1.2 us and a
GIL hand-over per message), flushed after every block so that a killed run loses at most the blocks
not yet written. foxglove-sdk provides the ``foxglove.*`` schemas and the scene message.

Blocks are encoded and written off the stepping thread: `write_block` puts the block on a
bounded queue (the caller waits only when `max_pending_blocks` are pending, so memory stays
bounded and no block is ever dropped) and a writer thread encodes, writes and flushes it.
A kill -9 therefore loses at most the queued blocks plus the one being written; what was
flushed stays a readable prefix. `close` drains the queue before the close record.
"""

from __future__ import annotations

import json
import queue
import threading
import time
from pathlib import Path
from typing import Any

import foxglove
import numpy as np
from foxglove import messages as fm

from .geometry import GeomShape, load_model, rotate, scene_geoms
from .header import Block, RunHeader
from .mcap_writer import McapWriter, StepRecords, message_record
from .protobuf_codec import FrameTransformsEncoder, RowCodec
from .protobuf_schema import file_descriptor_set_from_layout, schema_name_from_topic

FORMAT = "dualarm_sim.recording/1"
"""Value of ``dualarm_layout["format"]``; bump when the file layout changes."""
META_RUN = "dualarm_run"
META_LAYOUT = "dualarm_layout"
META_CLOSE = "dualarm_close"
ATTACH_XML = "model.xml"
ATTACH_MJB = "model.mjb"
TF_TOPIC = "/tf"
SCENE_TOPIC = "/scene"


def layout_metadata(header: RunHeader) -> dict[str, str]:
    """The ``dualarm_layout`` metadata record for `header`."""
    return {
        "format": FORMAT,
        "run_name": header.run_name,
        "topics": json.dumps([[t, [list(f) for f in lay]] for t, lay in header.topics.items()]),
        "body_names": json.dumps(list(header.body_names)),
        # MCAP metadata maps come back sorted; this restores the header's key order
        "metadata_keys": json.dumps(list(header.metadata)),
        "tf_topic": TF_TOPIC,
        "tf_parent_frame": "world",
    }


def _pose(pos: np.ndarray, quat_wxyz: np.ndarray) -> fm.Pose:
    x, y, z = (float(v) for v in pos)
    w, qx, qy, qz = (float(v) for v in quat_wxyz)
    return fm.Pose(
        position=fm.Vector3(x=x, y=y, z=z), orientation=fm.Quaternion(x=qx, y=qy, z=qz, w=w)
    )


def _color(rgba: np.ndarray) -> fm.Color:
    r, g, b, a = (float(v) for v in rgba)
    return fm.Color(r=r, g=g, b=b, a=a)


def scene_update_from_geoms(shapes: list[GeomShape]) -> fm.SceneUpdate:
    """One frame-locked ``SceneEntity`` per frame, holding that frame's geoms."""
    by_frame: dict[str, dict[str, Any]] = {}  # frame -> SceneEntity keyword -> primitives
    for s in shapes:
        prims = by_frame.setdefault(
            s.frame, {"cubes": [], "spheres": [], "cylinders": [], "triangles": []}
        )
        color = _color(s.rgba)
        r = float(s.size[0])
        if s.kind == "box":
            hx, hy, hz = (2 * float(v) for v in s.size)
            size = fm.Vector3(x=hx, y=hy, z=hz)
            prims["cubes"].append(
                fm.CubePrimitive(pose=_pose(s.pos, s.quat), size=size, color=color)
            )
        elif s.kind == "plane":
            hx, hy = (2 * float(v) for v in s.drawn_plane_half_sizes())
            size = fm.Vector3(x=hx, y=hy, z=1e-3)
            prims["cubes"].append(
                fm.CubePrimitive(pose=_pose(s.pos, s.quat), size=size, color=color)
            )
        elif s.kind in ("sphere", "ellipsoid"):
            d = [2 * r] * 3 if s.kind == "sphere" else [2 * float(v) for v in s.size]
            size = fm.Vector3(x=d[0], y=d[1], z=d[2])
            prims["spheres"].append(
                fm.SpherePrimitive(pose=_pose(s.pos, s.quat), size=size, color=color)
            )
        elif s.kind in ("cylinder", "capsule"):
            half = float(s.size[1])
            size = fm.Vector3(x=2 * r, y=2 * r, z=2 * half)
            prims["cylinders"].append(
                fm.CylinderPrimitive(
                    pose=_pose(s.pos, s.quat),
                    size=size,
                    bottom_scale=1.0,
                    top_scale=1.0,
                    color=color,
                )
            )
            if s.kind == "capsule":
                for sign in (-1.0, 1.0):
                    centre = s.pos + rotate(s.quat, np.array([0.0, 0.0, sign * half]))
                    ball = fm.Vector3(x=2 * r, y=2 * r, z=2 * r)
                    prims["spheres"].append(
                        fm.SpherePrimitive(pose=_pose(centre, s.quat), size=ball, color=color)
                    )
        elif s.kind == "mesh" and s.vertices is not None and s.faces is not None:
            points = [fm.Point3(x=float(a), y=float(b), z=float(c)) for a, b, c in s.vertices]
            prims["triangles"].append(
                fm.TriangleListPrimitive(
                    pose=_pose(s.pos, s.quat),
                    points=points,
                    color=color,
                    indices=[int(i) for i in s.faces.ravel()],
                )
            )
    entities = [
        fm.SceneEntity(
            timestamp=fm.Timestamp(sec=0, nsec=0),
            frame_id=frame,
            id=f"geoms/{frame}",
            frame_locked=True,
            **prims,
        )
        for frame, prims in by_frame.items()
    ]
    return fm.SceneUpdate(entities=entities)


class McapSink:
    """Writes the run to an MCAP file (see the module docstring for the contents).

    Args:
        path: output file.
        overwrite: replace an existing file (default: refuse).
        threaded: encode and write blocks on a writer thread (what runs use, `sinks.py`);
            False (default) writes and flushes each block before `write_block` returns.
        max_pending_blocks: bound of the writer queue [blocks].
    """

    def __init__(
        self,
        path: str | Path,
        *,
        overwrite: bool = False,
        threaded: bool = False,
        max_pending_blocks: int = 4,
    ) -> None:
        if max_pending_blocks < 1:
            raise ValueError(f"max_pending_blocks must be >= 1, got {max_pending_blocks}")
        self.path = Path(path)
        self.overwrite = overwrite
        self.threaded = threaded
        self.n_steps = 0
        """Rows (per-step messages per topic) written and flushed so far: states, one more
        than steps."""
        self._queue: queue.Queue[Block | None] = queue.Queue(maxsize=max_pending_blocks)
        self._worker: threading.Thread | None = None
        self._error: BaseException | None = None
        self._writer: McapWriter | None = None
        self._codecs: list[tuple[str, RowCodec]] = []  # per-step topics, in record order
        self._sequence: dict[int, int] = {}  # channel id -> messages written so far
        self.stage_cpu_s = {"encode": 0.0, "write": 0.0, "flush": 0.0}
        """CPU time [s] of the thread that wrote the blocks, per stage: protobuf encoding and
        laying out the chunk's records; the chunk's lz4, CRC and write; the per-block flush."""

    def open(self, header: RunHeader) -> None:
        """Create the file; write metadata, attachments, channels and the scene."""
        if self._writer is not None:
            raise RuntimeError("McapSink.open called twice")
        if self.path.exists() and not self.overwrite:
            raise FileExistsError(f"{self.path} exists (pass overwrite=True to replace it)")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._header = header
        self._writer = McapWriter(
            self.path, overwrite=self.overwrite, library=f"dualarm_sim {FORMAT}"
        )
        try:
            self._write_preamble(header)
        except BaseException:
            self._writer.abandon()
            self._writer = None
            raise
        if self.threaded:
            self._worker = threading.Thread(target=self._run, name="McapSink", daemon=True)
            self._worker.start()

    def _write_preamble(self, header: RunHeader) -> None:
        """Metadata, attachments, channels, the scene; flushed so a killed run keeps them."""
        w = self._writer
        assert w is not None
        w.add_metadata(META_LAYOUT, layout_metadata(header))
        if header.metadata:  # (an empty record is not written; the reader then uses {})
            w.add_metadata(META_RUN, header.metadata)
        now = time.time_ns()
        w.add_attachment(
            log_time=0,
            create_time=now,
            name=ATTACH_XML,
            media_type="application/xml",
            data=header.model_xml.encode(),
        )
        if header.model_mjb:
            w.add_attachment(
                log_time=0,
                create_time=now,
                name=ATTACH_MJB,
                media_type="application/octet-stream",
                data=header.model_mjb,
            )
        step_channels = []
        for topic, layout in header.topics.items():
            schema = w.add_schema(
                schema_name_from_topic(topic), "protobuf",
                file_descriptor_set_from_layout(topic, layout),
            )  # fmt: skip
            codec = RowCodec(layout)
            step_channels.append((w.add_channel(topic, "protobuf", schema), codec.message_length))
            self._codecs.append((topic, codec))
        self._steps = StepRecords(step_channels)
        self._tf_encoder = FrameTransformsEncoder(header.body_names)
        self._tf_channel = self._foxglove_channel(TF_TOPIC, fm.FrameTransforms.get_schema())
        scene = self._foxglove_channel(SCENE_TOPIC, fm.SceneUpdate.get_schema())
        self._sequence = {cid: 0 for cid, _ in step_channels} | {self._tf_channel: 0, scene: 0}
        shapes = scene_geoms(load_model(header), header.body_names)
        message = scene_update_from_geoms(shapes).encode()
        w.write_chunk([message_record(scene, 0, 0, message)],
                      {scene: (np.zeros(1, np.int64), np.zeros(1, np.int64))})  # fmt: skip
        w.flush()

    def _foxglove_channel(self, topic: str, schema: foxglove.Schema) -> int:
        """A channel of a ``foxglove.*`` message schema; returns its id."""
        assert self._writer is not None
        schema_id = self._writer.add_schema(schema.name, schema.encoding, schema.data)
        return self._writer.add_channel(topic, "protobuf", schema_id)

    def write_block(self, block: Block) -> None:
        """Queue the block for the writer thread (or write it now if not `threaded`)."""
        if self._writer is None:
            raise RuntimeError("McapSink is not open")
        self._raise_worker_error()
        if self._worker is None:
            self._write(block)
        else:
            self._queue.put(block)

    def _raise_worker_error(self) -> None:
        if self._error is not None:
            err, self._error = self._error, None
            raise RuntimeError("McapSink writer thread failed") from err

    def _run(self) -> None:
        while True:
            block = self._queue.get()
            if block is None:
                return
            if self._error is not None:
                continue  # keep draining so that the producer never blocks
            try:
                self._write(block)
            except BaseException as exc:  # re-raised on the caller's thread
                self._error = exc

    def _write(self, block: Block) -> None:
        """Encode the block into one chunk (vectorised), write it, flush; the writer thread's
        CPU time of each stage is added to `stage_cpu_s`."""
        assert self._writer is not None
        c0 = time.thread_time()
        steps, seq = self._steps, self._sequence
        t, n = block.t_ns, block.n_steps
        records = steps.records(t, [seq[cid] for cid, _ in steps.channels])  # reused buffer
        for j, (topic, codec) in enumerate(self._codecs):
            codec.encode_into(block.topics[topic], steps.data(records, j))
        # poses: a sample goes before the first step at or after it (time order in the file)
        tf_t = block.tf_t_ns
        tf_msgs = self._tf_encoder.encode_block(tf_t, block.tf_pose) if len(tf_t) else []
        tf_cid = self._tf_channel
        tf_records = [
            message_record(tf_cid, seq[tf_cid] + k, int(t_k), m)
            for k, (t_k, m) in enumerate(zip(tf_t.tolist(), tf_msgs, strict=True))
        ]
        before = np.searchsorted(t, tf_t, side="left")  # steps before each pose sample
        tf_len = np.array([len(r) for r in tf_records], np.int64)
        tf_bytes = np.concatenate([[0], np.cumsum(tf_len)])  # of the first j pose records
        size = steps.step_bytes
        # offset of step i's records: its predecessors' records and the poses before it
        step_start = np.arange(n) * size + tf_bytes[np.searchsorted(before, np.arange(n), "right")]
        flat = records.view(np.uint8).reshape(-1)
        pieces: list[bytes | memoryview] = []
        prev = 0
        for k, i in enumerate(before.tolist()):
            pieces += [flat[prev * size : i * size].data, tf_records[k]]
            prev = i
        pieces.append(flat[prev * size :].data)
        index = {
            cid: (t, step_start + off)
            for (cid, _), off in zip(steps.channels, steps.record_offsets, strict=True)
            if n
        }
        if len(tf_t):
            index[tf_cid] = (tf_t, before * size + tf_bytes[:-1])
        for cid, (times, _) in index.items():
            seq[cid] += len(times)
        c1 = time.thread_time()
        self._writer.write_chunk(pieces, index)
        c2 = time.thread_time()
        self._writer.flush()
        self.n_steps += n  # after the flush: these steps survive a kill
        c3 = time.thread_time()
        cpu = self.stage_cpu_s
        cpu["encode"] += c1 - c0
        cpu["write"] += c2 - c1
        cpu["flush"] += c3 - c2

    def close(self, status: str) -> None:
        """Write the ``dualarm_close`` record and finish the file (summary, footer)."""
        if self._writer is None:
            return
        if self._worker is not None:
            self._queue.put(None)
            self._worker.join()
            self._worker = None
        if self._error is not None:
            status = f"error: writer thread: {self._error!r}" if status == "ok" else status
        rows = self.n_steps
        self._writer.add_metadata(
            META_CLOSE, {"status": status, "n_rows": str(rows), "n_steps": str(max(rows - 1, 0))}
        )
        self._writer.close()
        self._writer = None
        self._raise_worker_error()
