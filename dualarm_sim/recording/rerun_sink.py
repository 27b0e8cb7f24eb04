"""`RerunSink`: the run as a Rerun recording, for looking at it.

- 3D: every drawable geom of the model (`geometry.scene_geoms`) logged once, static, under its
  body's entity; the body entities are moved by `Transform3D` series at the pose rate.
- Plots: every per-step field as `Scalars` on its own entity (``monitor/V``,
  ``control/sensor_force``; 6-wide fields of two units as two entities,
  `rerun_blueprint.field_parts`), sent with one `send_columns` call per entity per chunk;
  series names with units and explicit colours logged once (static `SeriesLines`).
- Derived from the same rows, per chunk: markers at setpoint jumps (V) and at audited steps
  with dV/dt - P_ref > `POSITIVE_DVDT_W`, an ``events`` text log, and the sensed force as an
  arrow at the follower's sensor at every pose sample (a pose sample's time is a step's time).
- Timeline ``sim_time``: a duration timeline of simulation time.
- The blueprint of `rerun_blueprint.build_blueprint`.

Uses a private `rr.RecordingStream`, never the global one. Blocks are converted and sent from a
worker thread through a bounded queue: in ``spawn`` mode a block is dropped (and counted in
`dropped_blocks`) rather than making the physics wait on a slow viewer (Rerun >= 0.29 applies
back-pressure in its gRPC sink); in ``save`` mode every block is kept (the caller waits only if
the queue of pending blocks is full). Rerun stores transforms as float32: this recording is
for display, the MCAP is the record.

Chunking is canonical: incoming blocks are re-cut into chunks of `chunk_steps` consecutive steps
counted from the first step, and each pose sample is sent with the chunk whose last step is the
first at or after it. The recording therefore depends only on the data, not on how the
producer split it into blocks, so a replay from the MCAP gives the same chunks as the live run
(``rerun rrd compare`` passes).
"""

from __future__ import annotations

import queue
import threading
import warnings
from pathlib import Path
from time import thread_time
from typing import Literal

import mujoco
import numpy as np
import rerun as rr

from .geometry import WORLD_FRAME, GeomShape, load_model, rotate, scene_geoms, xyzw_from_wxyz
from .header import Block, RunHeader
from .rerun_blueprint import (
    ARM_LABEL_HEIGHT_M,
    ARM_LABELS,
    AUDITED_RESIDUAL,
    AXES_ENTITY,
    EVENTS_ENTITY,
    FORCE_ARROW_ENTITY,
    FORCE_ARROW_M_PER_N,
    POSITIVE_DVDT_W,
    POSITIVE_MARKERS,
    SENSOR_BODY,
    SETPOINT_MARKERS,
    STATIC_GEOMS_ENTITY,
    TIMELINE,
    V_END,
    WORLD_AXES_M,
    WORLD_ENTITY,
    XYZ_COLOURS,
    body_entity,
    build_blueprint,
    topic_parts,
)
from .rerun_columns import ScalarColumns, TransformColumns

_STOP = object()


def _concat(blocks: list[Block], header: RunHeader) -> Block:
    """One block holding `blocks` in order."""
    if len(blocks) == 1:
        return blocks[0]
    n_bodies = len(header.body_names)
    if not blocks:
        return Block(
            t_ns=np.empty(0, np.int64),
            topics={t: np.empty((0, header.topic_width(t))) for t in header.topics},
            tf_t_ns=np.empty(0, np.int64),
            tf_pose=np.empty((0, n_bodies, 7)),
        )
    return Block(
        t_ns=np.concatenate([b.t_ns for b in blocks]),
        topics={t: np.concatenate([b.topics[t] for b in blocks]) for t in header.topics},
        tf_t_ns=np.concatenate([b.tf_t_ns for b in blocks]),
        tf_pose=np.concatenate([b.tf_pose for b in blocks]),
    )


def _timestep(header: RunHeader) -> float | None:
    """model.timestep [s] from the resolved scenario in the metadata (P_setpoint * h is the
    jump of V at a setpoint step), None if absent."""
    import tomllib

    try:
        model = tomllib.loads(header.metadata.get("scenario_toml", "")).get("model", {})
    except tomllib.TOMLDecodeError:
        return None
    h = model.get("timestep")
    return float(h) if isinstance(h, int | float) else None


def rerun_cli_path() -> Path:
    """The ``rerun`` binary bundled with rerun-sdk (``rerun_cli/rerun``): the viewer and CLI of
    exactly the installed SDK version, whether or not its venv is on PATH."""
    import rerun_cli

    return Path(rerun_cli.__file__).with_name("rerun")


def _rgba8(rgba: np.ndarray) -> np.ndarray:
    return np.clip(np.round(np.asarray(rgba) * 255.0), 0, 255).astype(np.uint8)


def geom_archetype(shape: GeomShape) -> rr.AsComponents | None:
    """Rerun archetype of one geom, posed in its frame (capsules start at an end cap)."""
    q = xyzw_from_wxyz(shape.quat)
    color = [_rgba8(shape.rgba)]
    solid = rr.components.FillMode.Solid
    r = float(shape.size[0])
    if shape.kind == "capsule":
        half = float(shape.size[1])
        start = shape.pos + rotate(shape.quat, np.array([0.0, 0.0, -half]))
        return rr.Capsules3D(
            lengths=[2 * half], radii=[r], translations=[start], quaternions=[q], colors=color
        )
    if shape.kind == "cylinder":
        return rr.Cylinders3D(
            lengths=[2 * float(shape.size[1])],
            radii=[r],
            centers=[shape.pos],
            quaternions=[q],
            colors=color,
            fill_mode=solid,
        )
    if shape.kind == "box":
        return rr.Boxes3D(
            half_sizes=[shape.size],
            centers=[shape.pos],
            quaternions=[q],
            colors=color,
            fill_mode=solid,
        )
    if shape.kind == "plane":
        hx, hy = shape.drawn_plane_half_sizes()
        return rr.Boxes3D(
            half_sizes=[[hx, hy, 5e-4]],
            centers=[shape.pos],
            quaternions=[q],
            colors=color,
            fill_mode=solid,
        )
    if shape.kind in ("sphere", "ellipsoid"):
        semi_axes = [r, r, r] if shape.kind == "sphere" else shape.size
        return rr.Ellipsoids3D(
            half_sizes=[semi_axes],
            centers=[shape.pos],
            quaternions=[q],
            colors=color,
            fill_mode=solid,
        )
    if shape.kind == "mesh" and shape.vertices is not None and shape.faces is not None:
        rot = np.empty(9)
        mujoco.mju_quat2Mat(rot, shape.quat)
        verts = shape.vertices @ rot.reshape(3, 3).T + shape.pos
        return rr.Mesh3D(
            vertex_positions=verts, triangle_indices=shape.faces, albedo_factor=color[0]
        )
    return None


class RerunSink:
    """Sends the run to Rerun.

    Args:
        mode: ``"save"`` (write `path`, an ``.rrd``) or ``"spawn"`` (start a viewer and stream
            to it; the user's Rerun settings are not changed).
        path: output ``.rrd`` for ``save``.
        application_id: Rerun application id (recordings of one id share a blueprint).
        recording_id: Rerun recording id; default a fresh random one.
        max_pending_blocks: bound of the worker queue [blocks].
        chunk_steps: steps per `send_columns` call per entity (default 5000: 5 s at 1 kHz).
            Each call has a fixed cost (~0.1-0.2 ms of CPU in the SDK, on the caller and on
            Rerun's threads) for ~50 entities, so 1000-step chunks cost ~2x the CPU per step of
            5000-step ones; a live viewer then updates every `chunk_steps` steps and a killed
            run's ``.rrd`` lacks up to that many steps (the MCAP is the record).
        drop_when_behind: drop a block instead of waiting when the queue is full; default True
            for ``spawn`` (never make the physics wait on a viewer), False for ``save``.
    """

    def __init__(
        self,
        *,
        mode: Literal["save", "spawn"] = "save",
        path: str | Path | None = None,
        application_id: str = "dualarm_sim",
        recording_id: str | None = None,
        max_pending_blocks: int = 4,
        chunk_steps: int = 5000,
        drop_when_behind: bool | None = None,
    ) -> None:
        if mode not in ("save", "spawn"):
            raise ValueError(f"mode must be 'save' or 'spawn', got {mode!r}")
        if mode == "save" and path is None:
            raise ValueError("mode='save' needs a path")
        if chunk_steps < 1:
            raise ValueError(f"chunk_steps must be >= 1, got {chunk_steps}")
        self.chunk_steps = chunk_steps
        self.mode = mode
        self.path = Path(path) if path is not None else None
        self.application_id = application_id
        self.recording_id = recording_id
        self.drop_when_behind = mode == "spawn" if drop_when_behind is None else drop_when_behind
        self.dropped_blocks = 0
        """Blocks not sent because the viewer could not keep up (``spawn`` mode only)."""
        self._queue: queue.Queue[object] = queue.Queue(maxsize=max_pending_blocks)
        self._worker: threading.Thread | None = None
        self._error: BaseException | None = None
        self._rec: rr.RecordingStream | None = None
        self.stage_cpu_s = {"columns": 0.0, "send_columns": 0.0, "markers": 0.0, "poses": 0.0}
        """CPU time [s] of the worker thread per stage: building the Arrow columns, the
        `send_columns` calls of the per-step entities (the SDK's work on the calling thread),
        the derived markers and force arrow, the body poses. Rerun's own threads (encoding,
        the file writer) are not in here: they show in the process CPU time."""

    # -- Sink interface -------------------------------------------------------------------

    def open(self, header: RunHeader) -> None:
        """Create the recording stream, attach the output, log blueprint and static data."""
        if self._rec is not None:
            raise RuntimeError("RerunSink.open called twice")
        self.header = header
        rec = rr.RecordingStream(
            self.application_id, recording_id=self.recording_id, send_properties=False
        )
        blueprint = build_blueprint(header)
        if self.mode == "save":
            assert self.path is not None
            self.path.parent.mkdir(parents=True, exist_ok=True)
            rec.save(self.path, default_blueprint=blueprint)
        else:
            # The user's own Rerun settings (analytics included) are left as they are.
            rr.spawn(
                recording=rec, default_blueprint=blueprint, executable_path=str(rerun_cli_path())
            )
        self._rec = rec
        self._fields = [(topic, part.entity, sl) for topic, part, sl in topic_parts(header)]
        self._scalars = ScalarColumns()
        self._transforms = TransformColumns()
        self._bodies = [body_entity(b) for b in header.body_names]
        self._columns = {  # (topic, field) -> column slice, for the derived markers and arrow
            (topic, name): sl for topic in header.topics
            for name, sl in header.field_slices(topic).items()
        }  # fmt: skip
        self._timestep = _timestep(header)  # [s], None if the metadata does not say
        self._sensor_body = (
            header.body_names.index(SENSOR_BODY) if SENSOR_BODY in header.body_names else None
        )
        self._t_first: int | None = None  # [ns] first step (worker-owned, as below)
        self._V_end: tuple[int, float] | None = None  # ([ns], [J]) the last step's V so far
        self._log_static(header)
        self._pending: list[Block] = []  # worker-owned: blocks not yet sent in full
        self._worker = threading.Thread(target=self._run, name="RerunSink", daemon=True)
        self._worker.start()

    def write_block(self, block: Block) -> None:
        """Queue the block for the worker (dropped if the queue is full and `drop_when_behind`)."""
        self._raise_worker_error()
        if self.drop_when_behind:
            try:
                self._queue.put_nowait(block)
            except queue.Full:
                if self.dropped_blocks == 0:
                    warnings.warn("Rerun viewer is behind: dropping blocks", stacklevel=2)
                self.dropped_blocks += 1
        else:
            self._queue.put(block)

    def close(self, status: str) -> None:
        """Drain the queue, log the run status, finish the output (``.rrd`` footer)."""
        if self._rec is None:
            return
        if self._worker is not None:
            self._queue.put(_STOP)
            self._worker.join()
            self._worker = None
        rec, self._rec = self._rec, None
        rec.log("run/status", rr.TextDocument(f"status: {status}"), static=True)
        try:
            rec.flush(timeout_sec=60.0 if self.mode == "save" else 5.0)
        except Exception as exc:  # a slow or closed viewer must not fail the run
            warnings.warn(f"Rerun flush did not complete: {exc}", stacklevel=2)
        rec.disconnect()
        self._raise_worker_error()

    # -- internals ------------------------------------------------------------------------

    def _raise_worker_error(self) -> None:
        if self._error is not None:
            err, self._error = self._error, None
            raise RuntimeError("RerunSink worker failed") from err

    def _run(self) -> None:
        while True:
            item = self._queue.get()
            if self._error is not None:
                if item is _STOP:
                    return
                continue  # keep draining so that producers never block
            try:
                if item is _STOP:
                    self._send_pending(final=True)
                    return
                self._pending.append(item)  # type: ignore[arg-type]
                self._send_pending(final=False)
            except BaseException as exc:  # re-raised on the caller's thread
                self._error = exc
                if item is _STOP:
                    return

    def _send_pending(self, *, final: bool) -> None:
        """Send every full chunk of pending steps (and, if `final`, the rest)."""
        n_pending = sum(b.n_steps for b in self._pending)
        if n_pending < self.chunk_steps and not final:
            return
        merged = _concat(self._pending, self.header)
        self._pending = []
        start, n = 0, merged.n_steps
        while n - start >= self.chunk_steps or (final and start < n):
            stop = min(start + self.chunk_steps, n)
            last_chunk = final and stop == n
            t_last = merged.t_ns[stop - 1]
            lo = -(2**63) if start == 0 else merged.t_ns[start - 1]
            sel = merged.tf_t_ns > lo
            if not last_chunk:
                sel &= merged.tf_t_ns <= t_last
            self._send(
                Block(
                    t_ns=merged.t_ns[start:stop],
                    topics={t: a[start:stop] for t, a in merged.topics.items()},
                    tf_t_ns=merged.tf_t_ns[sel],
                    tf_pose=merged.tf_pose[sel],
                )
            )
            start = stop
        if final and n == 0 and len(merged.tf_t_ns):
            self._send(merged)  # poses without steps
        if final:
            self._send_V_end()
        elif not final:
            lo = merged.t_ns[start - 1] if start else -(2**63)
            keep = merged.tf_t_ns > lo
            self._pending = [
                Block(
                    t_ns=merged.t_ns[start:],
                    topics={t: a[start:] for t, a in merged.topics.items()},
                    tf_t_ns=merged.tf_t_ns[keep],
                    tf_pose=merged.tf_pose[keep],
                )
            ]

    def _log_static(self, header: RunHeader) -> None:
        rec = self._rec
        assert rec is not None
        rec.send_recording_name(header.run_name)
        lines = [f"# {header.run_name}", ""]
        for key, value in header.metadata.items():
            if "\n" in value:
                lines += [f"## {key}", "", "```", value, "```", ""]
            else:
                lines.append(f"- **{key}**: {value}")
        rec.log(
            "run/metadata",
            rr.TextDocument("\n".join(lines), media_type="text/markdown"),
            static=True,
        )
        rec.log(WORLD_ENTITY, rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        for _, part, _ in topic_parts(header):
            rec.log(
                part.entity,
                rr.SeriesLines(names=list(part.names), colors=list(part.colors)),
                static=True,
            )
        rec.log(
            SETPOINT_MARKERS,
            rr.SeriesPoints(names=["setpoint jump: V after [J]"], colors=[(200, 120, 255)],
                            markers=["diamond"], marker_sizes=[6.0]),
            static=True,
        )  # fmt: skip
        rec.log(
            POSITIVE_MARKERS,
            rr.SeriesPoints(names=[f"dV/dt - P_ref > {POSITIVE_DVDT_W:g} W, audited [W]"],
                            colors=[(255, 60, 60)], markers=["cross"], marker_sizes=[4.0]),
            static=True,
        )  # fmt: skip
        rec.log(
            V_END,
            rr.SeriesLines(names=["V_end: V at the end of the run [J]"], colors=[(160, 160, 160)]),
            static=True,
        )
        rec.log(
            AUDITED_RESIDUAL,
            rr.SeriesPoints(names=["residual, audited steps [W]"], colors=[(255, 221, 87)],
                            markers=["circle"], marker_sizes=[1.5]),
            static=True,
        )  # fmt: skip
        rec.log(
            AXES_ENTITY,
            rr.Arrows3D(vectors=np.eye(3) * WORLD_AXES_M, colors=list(XYZ_COLOURS),
                        labels=["x", "y", "z"], show_labels=True),
            static=True,
        )  # fmt: skip
        for label, body, colour in ARM_LABELS:
            if body in header.body_names:
                rec.log(
                    f"{body_entity(body)}/label",
                    rr.Points3D([[0.0, 0.0, ARM_LABEL_HEIGHT_M]], radii=[0.02], colors=[colour],
                                labels=[label], show_labels=True),
                    static=True,
                )  # fmt: skip
        if self._sensor_body is not None and ("/control", "sensor_force") in self._columns:
            rec.log(
                FORCE_ARROW_ENTITY,
                rr.Arrows3D.from_fields(
                    labels=[f"F_s (sensed force, {FORCE_ARROW_M_PER_N * 100:g} cm per N)"],
                    show_labels=True, colors=[(255, 235, 0)], radii=[0.008],
                ),
                static=True,
            )  # fmt: skip
        seen: set[str] = set()
        for shape in scene_geoms(load_model(header), header.body_names):
            archetype = geom_archetype(shape)
            if archetype is None:
                continue
            parent = STATIC_GEOMS_ENTITY if shape.frame == WORLD_FRAME else body_entity(shape.frame)
            entity = f"{parent}/{rr.escape_entity_path_part(shape.name)}"
            if entity in seen:
                continue
            seen.add(entity)
            rec.log(entity, archetype, static=True)

    def _column(self, block: Block, topic: str, name: str) -> np.ndarray | None:
        sl = self._columns.get((topic, name))
        return None if sl is None else block.topics[topic][:, sl]

    def _send_markers(self, block: Block) -> None:
        """Setpoint jumps (V after the jump, an event line) and positive audited dV/dt."""
        rec = self._rec
        assert rec is not None
        P_set = self._column(block, "/monitor", "P_setpoint")
        V = self._column(block, "/monitor", "V")
        if V is not None:  # for the V_end line: O(1) memory, whatever the run length
            self._t_first = int(block.t_ns[0]) if self._t_first is None else self._t_first
            self._V_end = (int(block.t_ns[-1]), float(V[-1, 0]))
        if P_set is not None and V is not None:
            idx = np.flatnonzero(P_set[:, 0])
            if idx.size:
                time = [rr.TimeColumn(TIMELINE, duration=block.t_ns[idx].astype("timedelta64[ns]"))]
                rec.send_columns(SETPOINT_MARKERS, indexes=time,
                                 columns=[self._scalars.column(V[idx])])  # fmt: skip
                h = self._timestep
                text = [
                    f"setpoint step: V jumps by {P_set[i, 0] * h:+.6g} J" if h else "setpoint step"
                    for i in idx
                ]
                level = ["INFO"] * len(idx)
                rec.send_columns(
                    EVENTS_ENTITY, indexes=time, columns=rr.TextLog.columns(text=text, level=level)
                )
        dVdt = self._column(block, "/monitor", "dVdt")
        audited = self._column(block, "/monitor", "audited")
        residual = self._column(block, "/monitor", "residual")
        if residual is not None and audited is not None:
            idx = np.flatnonzero(audited[:, 0] > 0.5)
            if idx.size:
                time = [rr.TimeColumn(TIMELINE, duration=block.t_ns[idx].astype("timedelta64[ns]"))]
                rec.send_columns(AUDITED_RESIDUAL, indexes=time,
                                 columns=[self._scalars.column(residual[idx])])  # fmt: skip
        if dVdt is not None and audited is not None:
            # the verdict's sign test: dV/dt against the reference port's power (THEORY 7;
            # P_ref = 0 with fixed targets, and in recordings made before it existed)
            P_ref = self._column(block, "/monitor", "P_ref")
            net = dVdt[:, 0] - (0.0 if P_ref is None else P_ref[:, 0])
            idx = np.flatnonzero((audited[:, 0] > 0.5) & (net > POSITIVE_DVDT_W))
            if idx.size:
                time = [rr.TimeColumn(TIMELINE, duration=block.t_ns[idx].astype("timedelta64[ns]"))]
                rec.send_columns(POSITIVE_MARKERS, indexes=time,
                                 columns=[self._scalars.column(dVdt[idx])])  # fmt: skip

    def _send_V_end(self) -> None:
        """V's final value as a flat line over the run: the reference V settles to (PF's V
        ends negative; V itself is not redefined). Two points, sent once at the end."""
        rec = self._rec
        assert rec is not None
        if self._V_end is None or self._t_first is None:
            return
        t = np.array([self._t_first, self._V_end[0]], np.int64)
        time = [rr.TimeColumn(TIMELINE, duration=t.astype("timedelta64[ns]"))]
        values = np.full(2, self._V_end[1])
        rec.send_columns(V_END, indexes=time, columns=rr.Scalars.columns(scalars=values))

    def _send_force_arrow(self, block: Block) -> None:
        """The sensed force F_s at the sensor body, at every pose sample that is a step."""
        rec = self._rec
        assert rec is not None
        F = self._column(block, "/control", "sensor_force")
        if F is None or self._sensor_body is None or not (len(block.tf_t_ns) and block.n_steps):
            return
        k = np.searchsorted(block.t_ns, block.tf_t_ns)
        ok = k < block.n_steps
        ok[ok] = block.t_ns[k[ok]] == block.tf_t_ns[ok]
        if not ok.any():
            return
        time = [rr.TimeColumn(TIMELINE, duration=block.tf_t_ns[ok].astype("timedelta64[ns]"))]
        rec.send_columns(
            FORCE_ARROW_ENTITY,
            indexes=time,
            columns=rr.Arrows3D.columns(
                vectors=np.ascontiguousarray(F[k[ok]] * FORCE_ARROW_M_PER_N),
                origins=np.ascontiguousarray(block.tf_pose[ok, self._sensor_body, 0:3]),
            ),
        )

    def _send(self, block: Block) -> None:
        """One chunk: every per-step entity, the derived markers and arrow, the body poses;
        the worker's CPU time of each stage is added to `stage_cpu_s`."""
        rec = self._rec
        assert rec is not None
        cpu = self.stage_cpu_s
        if block.n_steps:
            c0 = thread_time()
            # one time column (its Arrow array built once) for every entity
            time = [rr.TimeColumn(TIMELINE, duration=block.t_ns.astype("timedelta64[ns]"))]
            columns = [
                (entity, self._scalars.column(block.topics[topic][:, sl]))
                for topic, entity, sl in self._fields
            ]
            c1 = thread_time()
            for entity, column in columns:
                rec.send_columns(entity, indexes=time, columns=[column])
            c2 = thread_time()
            self._send_markers(block)
            self._send_force_arrow(block)
            c3 = thread_time()
            cpu["columns"] += c1 - c0
            cpu["send_columns"] += c2 - c1
            cpu["markers"] += c3 - c2
        if len(block.tf_t_ns):
            c0 = thread_time()
            time = [rr.TimeColumn(TIMELINE, duration=block.tf_t_ns.astype("timedelta64[ns]"))]
            quat = xyzw_from_wxyz(block.tf_pose[:, :, 3:7])
            for b, entity in enumerate(self._bodies):
                pose = self._transforms.columns(block.tf_pose[:, b, 0:3], quat[:, b])
                rec.send_columns(entity, indexes=time, columns=pose)
            cpu["poses"] += thread_time() - c0
