"""Tests of dualarm_sim.recording: header validation, the vectorised protobuf codec against
google.protobuf, MCAP round trip (float64-exact), model attachments, recovery of a SIGKILLed
writer, Rerun .rrd (live and replayed) read back by Rerun's own tools, and the static report.

Synthetic data on a small real MuJoCo model built here (two 'arm' bodies with capsules, a load,
a world-fixed plane); body names carry MuJoCo's ``leader/`` style prefixes.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import mujoco
import numpy as np
import pytest
from foxglove.messages import FrameTransforms
from mcap.reader import make_reader

from dualarm_sim.recording import (
    Block,
    McapSink,
    Recorder,
    RerunSink,
    RunHeader,
    make_report,
    read_run,
    replay_to_rerun,
)
from dualarm_sim.recording.protobuf_codec import FrameTransformsEncoder, RowCodec
from dualarm_sim.recording.protobuf_schema import (
    file_descriptor_set_from_layout,
    message_class_from_schema,
    schema_name_from_topic,
)
from dualarm_sim.recording.rerun_blueprint import PLOT_TABS, SCENE_VIEW
from dualarm_sim.recording.rerun_sink import rerun_cli_path

# The bundled binary itself: `python -m rerun_cli` does not pass the exit code on.
RERUN_CLI = [str(rerun_cli_path())]
DT = 0.001  # [s]
MODEL_XML = """
<mujoco model="two_links">
  <worldbody>
    <geom name="floor" type="plane" size="1 1 0.05" rgba="0.8 0.8 0.8 1"/>
    <body name="leader/link" pos="0 -0.3 0.5">
      <freejoint/>
      <geom name="leader/capsule" type="capsule" fromto="0 0 0 0.3 0 0" size="0.03"/>
      <geom type="box" size="0.02 0.03 0.04" pos="0.3 0 0"/>
    </body>
    <body name="follower/link" pos="0 0.3 0.5">
      <freejoint/>
      <geom name="follower/capsule" type="capsule" fromto="0 0 0 0.3 0 0" size="0.03"/>
    </body>
    <body name="load" pos="0.3 0 0.5">
      <freejoint/>
      <geom name="load" type="cylinder" size="0.05 0.2" rgba="0.9 0.5 0.1 1"/>
      <geom name="sensor" type="sphere" size="0.02" pos="0 0 0.2"/>
    </body>
  </worldbody>
</mujoco>
"""
TOPICS = {
    "/monitor": (("V", 1), ("dVdt", 1), ("dVdt_predicted", 1), ("residual", 1)),
    "/control": (
        ("pose_error_leader", 6),
        ("pose_error_follower", 6),
        ("sensor_force", 3),
        ("sensor_torque", 3),
        ("internal_force", 1),
        ("tau", 12),
    ),
}
BODIES = ("leader/link", "follower/link", "load")


def make_header() -> RunHeader:
    spec = mujoco.MjSpec.from_string(MODEL_XML)
    model = spec.compile()
    mjb = np.zeros(mujoco.mj_sizeModel(model), np.uint8)
    mujoco.mj_saveModel(model, None, mjb)
    return RunHeader(
        run_name="synthetic",
        metadata={"scenario_toml": 'name = "synthetic"\n[record]\ntf_rate_hz = 100\n', "k": "v"},
        model_xml=spec.to_xml(),
        model_mjb=mjb.tobytes(),
        topics=TOPICS,
        body_names=BODIES,
    )


def synthetic(
    header: RunHeader, n_steps: int, seed: int = 0, *, awkward: bool = True
) -> dict[str, np.ndarray]:
    """Deterministic rows per topic, shape (n_steps, width): awkward float64 values (huge,
    tiny, NaN, -0, inf, subnormal) or, with ``awkward=False``, smooth decaying sines."""
    rng = np.random.default_rng(seed)
    out = {}
    for topic in header.topics:
        shape = (n_steps, header.topic_width(topic))
        if awkward:
            a = rng.standard_normal(shape) * 10.0 ** rng.integers(-300, 300, shape)
            a.flat[:5] = [np.nan, -0.0, np.inf, -np.inf, 5e-324]
        else:
            t = np.arange(n_steps)[:, None] * DT
            a = np.exp(-t) * np.sin(2 * np.pi * (1 + rng.uniform(0, 3, shape[1])) * t)
        out[topic] = a
    return out


def synthetic_poses(n: int, n_bodies: int, seed: int = 1) -> np.ndarray:
    """Shape (n, n_bodies, 7): xyz [m], unit quaternions wxyz."""
    rng = np.random.default_rng(seed)
    pose = rng.standard_normal((n, n_bodies, 7))
    pose[..., 3:] /= np.linalg.norm(pose[..., 3:], axis=-1, keepdims=True)
    return pose


def record(
    header: RunHeader,
    sinks: list,
    n_steps: int,
    *,
    block_steps: int = 1000,
    awkward: bool = True,
    pose_lead: int = 0,
) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """Drive a Recorder like the runner does; returns the appended rows and poses.

    ``pose_lead``: poses are appended that many steps ahead of the rows (the runner's monitor
    emits a row a few steps late), so pose samples straddle block boundaries.
    """
    rows = synthetic(header, n_steps, awkward=awkward)
    poses = synthetic_poses(n_steps, len(header.body_names))
    with Recorder(header, sinks, block_steps=block_steps, timestep=DT) as rec:
        for k in range(n_steps + pose_lead):
            if k < n_steps and rec.pose_due(k * 1_000_000):
                rec.append_pose(k * 1_000_000, poses[k])
            i = k - pose_lead
            if i >= 0:
                rec.append(i * 1_000_000, {t: rows[t][i] for t in rows})
    return rows, poses


def bits(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a, np.float64).view(np.uint64)


@pytest.fixture(scope="module")
def header() -> RunHeader:
    return make_header()


@pytest.fixture(scope="module")
def live(tmp_path_factory: pytest.TempPathFactory, header: RunHeader) -> dict:
    """One complete run, 2500 steps at 1 kHz, recorded to MCAP and .rrd at once."""
    d = tmp_path_factory.mktemp("live")
    sinks = [McapSink(d / "run.mcap"), RerunSink(mode="save", path=d / "live.rrd")]
    rows, poses = record(header, sinks, 2500, pose_lead=3)
    return {"dir": d, "mcap": d / "run.mcap", "rrd": d / "live.rrd", "rows": rows, "poses": poses}


@pytest.fixture(scope="module")
def smooth(tmp_path_factory: pytest.TempPathFactory, header: RunHeader) -> dict:
    """A run of smooth signals (no NaN: `rerun rrd compare` holds NaN != NaN), 2345 steps."""
    d = tmp_path_factory.mktemp("smooth")
    sinks = [McapSink(d / "run.mcap"), RerunSink(mode="save", path=d / "live.rrd")]
    record(header, sinks, 2345, block_steps=700, awkward=False, pose_lead=3)
    return {"mcap": d / "run.mcap", "rrd": d / "live.rrd"}


# -- header and recorder ----------------------------------------------------------------------


def test_header_validates_and_is_frozen(header: RunHeader) -> None:
    assert header.topic_width("/control") == 31
    assert header.field_slices("/control")["sensor_force"] == slice(12, 15)
    with pytest.raises(AttributeError):
        header.run_name = "x"  # type: ignore[misc]
    good = {
        "run_name": "r",
        "metadata": {},
        "model_xml": MODEL_XML,
        "model_mjb": b"",
        "body_names": ("load",),
    }
    for topics, match in [
        ({"/m": (("1bad", 1),)}, "identifier"),
        ({"/m": (("a", 0),)}, "width"),
        ({"/m": (("a", 1), ("a", 2))}, "duplicate"),
        ({"/tf": (("a", 1),)}, "reserved"),
        ({"m": (("a", 1),)}, "topic name"),
    ]:
        with pytest.raises(ValueError, match=match):
            RunHeader(topics=topics, **good)
    with pytest.raises(KeyError, match="topics are"):
        header.topic_width("/nope")


@pytest.mark.parametrize(("rate_hz", "dt_ns"), [(100.0, 1_000_000), (30.0, 250_000), (0.0, 1_000)])
def test_poses_due_of_a_block_equal_pose_due_step_by_step(
    header: RunHeader, rate_hz: float, dt_ns: int
) -> None:
    """The block form picks the same steps as asking `pose_due` before every step (a rate
    that does not divide the step grid, and no poses at all, included), across blocks."""
    pose = np.zeros((len(header.body_names), 7))

    def recorder() -> Recorder:
        return Recorder(header, [], block_steps=1000, tf_rate_hz=rate_hz, timestep=dt_ns * 1e-9)

    t = np.arange(1, 3001, dtype=np.int64) * dt_ns + 7  # (off the pose grid by 7 ns)
    step_by_step, by_block = recorder(), recorder()
    want = []
    for i, t_i in enumerate(t):
        if step_by_step.pose_due(int(t_i)):
            step_by_step.append_pose(int(t_i), pose)
            want.append(i)
    got = []
    for lo in range(0, len(t), 337):
        for i in by_block.poses_due(t[lo : lo + 337]):
            by_block.append_pose(int(t[lo + i]), pose)
            got.append(lo + int(i))
    assert got == want and (len(want) > 10 or rate_hz == 0.0)


def test_recorder_blocks_poses_and_errors(header: RunHeader) -> None:
    class Collect:
        def open(self, h: RunHeader) -> None:
            self.blocks: list[Block] = []

        def write_block(self, block: Block) -> None:
            self.blocks.append(block)

        def close(self, status: str) -> None:
            self.status = status

    sink = Collect()
    rows, _ = record(header, [sink], 2345, block_steps=1000)
    assert [b.n_steps for b in sink.blocks] == [1000, 1000, 345]
    assert sink.status == "ok"
    tf_t = np.concatenate([b.tf_t_ns for b in sink.blocks])
    np.testing.assert_array_equal(tf_t, np.arange(0, 2345, 10) * 1_000_000)  # 100 Hz
    got = np.concatenate([b.topics["/control"] for b in sink.blocks])
    assert np.array_equal(bits(got), bits(rows["/control"]))

    rec = Recorder(header, [Collect()], timestep=DT)
    good = {t: np.zeros(header.topic_width(t)) for t in header.topics}
    rec.append(0, good)
    with pytest.raises(ValueError, match="increase"):
        rec.append(0, good)
    with pytest.raises(ValueError, match="shape"):
        rec.append(1, {**good, "/monitor": np.zeros(1)})  # would silently broadcast
    with pytest.raises(KeyError):
        rec.append(2, {"/monitor": good["/monitor"]})
    rec.close("ok")

    failing = Collect()
    with pytest.raises(RuntimeError), Recorder(header, [failing], timestep=DT):
        raise RuntimeError("physics diverged")
    assert failing.status.startswith("error: RuntimeError")


def test_append_block_gives_the_blocks_of_per_row_appends(header: RunHeader) -> None:
    """The runner hands over runs of rows of any length (`append_block`) at the points where
    it used to loop over `append`; the sinks must get the same blocks, poses included, and bad
    input is refused."""

    class Collect:
        def open(self, h: RunHeader) -> None:
            self.blocks: list[Block] = []

        def write_block(self, block: Block) -> None:
            self.blocks.append(block)

        def close(self, status: str) -> None:
            pass

    n, lead = 2345, 3
    rows = synthetic(header, n)
    poses = synthetic_poses(n, len(header.body_names))
    per_row, bulk = Collect(), Collect()
    rng = np.random.default_rng(5)
    with (
        Recorder(header, [per_row], block_steps=700, timestep=DT) as a,
        Recorder(header, [bulk], block_steps=700, timestep=DT) as b,
    ):
        done = 0
        for k in range(n + lead):
            if k < n and a.pose_due(k * 1_000_000):
                a.append_pose(k * 1_000_000, poses[k])
                b.append_pose(k * 1_000_000, poses[k])
            if k - lead + 1 - done >= int(rng.integers(1, 900)) or k == n + lead - 1:
                stop = k - lead + 1  # pieces shorter and longer than a block
                for i in range(done, stop):
                    a.append(i * 1_000_000, {tp: rows[tp][i] for tp in rows})
                t = np.arange(done, stop) * 1_000_000
                b.append_block(t, {tp: rows[tp][done:stop] for tp in rows})
                done = stop
    assert [x.n_steps for x in bulk.blocks] == [700, 700, 700, 245]
    assert [x.n_steps for x in per_row.blocks] == [700, 700, 700, 245]
    for x, y in zip(per_row.blocks, bulk.blocks, strict=True):
        np.testing.assert_array_equal(x.t_ns, y.t_ns)
        np.testing.assert_array_equal(x.tf_t_ns, y.tf_t_ns)
        assert np.array_equal(bits(x.tf_pose), bits(y.tf_pose))
        for topic in rows:
            assert np.array_equal(bits(x.topics[topic]), bits(y.topics[topic])), topic
    got = np.concatenate([x.tf_t_ns for x in bulk.blocks])  # every pose once, none dropped
    np.testing.assert_array_equal(got, np.arange(0, n, 10) * 1_000_000)

    rec = Recorder(header, [Collect()], timestep=DT)
    good = {t: np.zeros((2, header.topic_width(t))) for t in header.topics}
    rec.append_block(np.array([0, 1]), good)
    with pytest.raises(ValueError, match="increase"):
        rec.append_block(np.array([1, 2]), good)
    with pytest.raises(ValueError, match="increase"):
        rec.append_block(np.array([5, 5]), good)
    with pytest.raises(ValueError, match="shape"):
        rec.append_block(np.array([7, 8]), {**good, "/monitor": np.zeros((1, 19))})
    rec.close("ok")


def test_threaded_mcap_sink_writes_the_same_run(header: RunHeader, tmp_path: Path) -> None:
    """The writer-thread MCAP sink (what runs use) holds exactly what the synchronous one
    does, and bounds its queue (the producer waits; nothing is dropped)."""
    runs = {}
    for threaded in (False, True):
        path = tmp_path / f"threaded_{threaded}.mcap"
        sink = McapSink(path, threaded=threaded, max_pending_blocks=1)
        rows, poses = record(header, [sink], 2345, block_steps=300, pose_lead=3)
        runs[threaded] = read_run(path, recover=False)
        assert sink.n_steps == 2345 and sink._queue.maxsize == 1
    a, b = runs[False], runs[True]
    assert not b.recovered and b.status == "ok" and b.n_steps == 2345
    np.testing.assert_array_equal(a.t_ns, b.t_ns)
    np.testing.assert_array_equal(a.tf_t_ns, b.tf_t_ns)
    assert np.array_equal(bits(b.tf_pose), bits(poses[::10]))
    for topic in rows:
        assert np.array_equal(bits(b.topics[topic]), bits(rows[topic])), topic
        assert np.array_equal(bits(a.topics[topic]), bits(b.topics[topic])), topic


# -- protobuf codec against google.protobuf -------------------------------------------------


def test_row_codec_matches_protobuf_exactly() -> None:
    layout = TOPICS["/control"]
    cls = message_class_from_schema(
        schema_name_from_topic("/control"), file_descriptor_set_from_layout("/control", layout)
    )
    codec = RowCodec(layout)
    rows = np.random.default_rng(3).uniform(0.5, 2.0, (50, codec.width))  # no zeros
    msgs = codec.encode_block(rows)
    for i in (0, 49):
        kwargs, start = {}, 0
        for name, w in layout:
            kwargs[name] = rows[i, start] if w == 1 else rows[i, start : start + w]
            start += w
        assert cls(**kwargs).SerializeToString() == msgs[i]  # byte-identical to protobuf
    odd = synthetic(make_header(), 50)["/control"]
    msgs = codec.encode_block(odd)
    assert np.array_equal(bits(codec.decode_block(msgs)), bits(odd))
    decoded = cls.FromString(msgs[0])
    assert np.isnan(decoded.pose_error_leader[0]) and list(decoded.tau) == list(odd[0, 19:31])


def test_frame_transforms_encoder_matches_protobuf() -> None:
    cls = message_class_from_schema("foxglove.FrameTransforms", FrameTransforms.get_schema().data)
    poses = synthetic_poses(4, len(BODIES))
    t_ns = np.array([0, 10_000_000, 1_000_000_000, 123_456_789_012], np.int64)
    msgs = FrameTransformsEncoder(BODIES).encode_block(t_ns, poses)
    for i, raw in enumerate(msgs):
        msg = cls.FromString(raw)
        assert msg.SerializeToString() == raw
        for b, tr in enumerate(msg.transforms):
            assert (tr.parent_frame_id, tr.child_frame_id) == ("world", BODIES[b])
            assert tr.timestamp.seconds * 10**9 + tr.timestamp.nanos == t_ns[i]
            q = tr.rotation  # xyzw in the message, wxyz in MuJoCo
            got = [tr.translation.x, tr.translation.y, tr.translation.z, q.w, q.x, q.y, q.z]
            assert got == poses[i, b].tolist()


def test_scene_geoms_frames_and_capsule_end_caps(header: RunHeader) -> None:
    from dualarm_sim.recording.geometry import load_model, rotate, scene_geoms

    shapes = {s.name: s for s in scene_geoms(load_model(header), header.body_names)}
    assert shapes["floor"].frame == "world" and shapes["load"].frame == "load"
    cap = shapes["leader/capsule"]  # fromto 0 0 0 -> 0.3 0 0 in the body frame
    assert cap.frame == "leader/link" and cap.kind == "capsule"
    half = cap.size[1]
    start = cap.pos + rotate(cap.quat, np.array([0.0, 0.0, -half]))  # Rerun's capsule origin
    end = start + rotate(cap.quat, np.array([0.0, 0.0, 2 * half]))
    ends = sorted([tuple(np.round(start, 12)), tuple(np.round(end, 12))])
    assert np.allclose(ends, [(0.0, 0.0, 0.0), (0.3, 0.0, 0.0)], atol=1e-12)


# -- MCAP ------------------------------------------------------------------------------------


def test_mcap_round_trip_is_exact(live: dict, header: RunHeader) -> None:
    run = read_run(live["mcap"], recover=False)
    assert not run.recovered and run.status == "ok" and run.n_steps == 2500
    assert run.bytes_read == run.bytes_total
    assert run.header == header
    assert list(run.header.metadata) == list(header.metadata)  # key order survives
    np.testing.assert_array_equal(run.t_ns, np.arange(2500) * 1_000_000)
    for topic, rows in live["rows"].items():
        assert np.array_equal(bits(run.topics[topic]), bits(rows)), topic
    np.testing.assert_array_equal(run.tf_t_ns, np.arange(0, 2500, 10) * 1_000_000)
    assert np.array_equal(bits(run.tf_pose), bits(live["poses"][::10]))
    assert np.array_equal(
        bits(run.field("/control", "sensor_force")), bits(live["rows"]["/control"][:, 12:15])
    )


def test_mcap_decodes_with_standard_reader_and_protobuf(live: dict) -> None:
    """The plain `mcap` reader (summary, index) + protobuf classes from the stored schemas."""
    counts: dict[str, int] = {}
    with live["mcap"].open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics.message_count == 2 * 2500 + 250 + 1
        classes: dict[int, type] = {}
        for schema, channel, message in reader.iter_messages():
            if schema.id not in classes:
                classes[schema.id] = message_class_from_schema(schema.name, schema.data)
            msg = classes[schema.id].FromString(message.data)
            assert message.log_time == message.publish_time
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            if channel.topic == "/monitor" and message.log_time == 7_000_000:
                assert bits(np.array([msg.V]))[0] == bits(live["rows"]["/monitor"][7, :1])[0]
            if channel.topic == "/control" and message.log_time == 7_000_000:
                assert list(msg.sensor_force) == live["rows"]["/control"][7, 12:15].tolist()
            if channel.topic == "/scene":
                assert schema.name == "foxglove.SceneUpdate"
                entities = {e.frame_id: e for e in msg.entities}
                assert set(entities) == {"world", *BODIES}
                assert all(e.frame_locked for e in entities.values())
                leader = entities["leader/link"]  # capsule = cylinder + two spheres, and a box
                assert (len(leader.cylinders), len(leader.spheres), len(leader.cubes)) == (1, 2, 1)
        assert {a.name for a in reader.iter_attachments()} == {"model.xml", "model.mjb"}
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    assert counts == {"/monitor": 2500, "/control": 2500, "/tf": 250, "/scene": 1}
    assert meta["dualarm_run"]["k"] == "v" and meta["dualarm_close"]["status"] == "ok"


def test_mcap_indexes_checksums_and_statistics_are_exact(live: dict) -> None:
    """The writer's own bookkeeping, checked against the file: every MessageIndex entry points
    at a Message record of its channel and log time inside its chunk, every message is indexed
    once, chunk CRCs and sizes match the decompressed records (the seeking reader validates
    the CRCs), and the summary's statistics count what is in the file."""
    import struct
    import zlib

    import lz4.frame
    from mcap.reader import SeekingReader
    from mcap.records import Chunk, MessageIndex
    from mcap.stream_reader import StreamReader

    chunks: list[tuple[Chunk, list[MessageIndex]]] = []
    with live["mcap"].open("rb") as f:
        for record in StreamReader(f, emit_chunks=True).records:
            if isinstance(record, Chunk):
                chunks.append((record, []))
            elif isinstance(record, MessageIndex):
                chunks[-1][1].append(record)
    counts: dict[int, int] = {}
    for chunk, indexes in chunks:
        data = lz4.frame.decompress(chunk.data)
        assert len(data) == chunk.uncompressed_size and zlib.crc32(data) == chunk.uncompressed_crc
        starts = set()
        offset = 0
        while offset < len(data):  # every Message record of the chunk
            opcode, length = struct.unpack_from("<BQ", data, offset)
            assert opcode == 0x05
            starts.add(offset)
            offset += 9 + length
        assert offset == len(data)
        indexed = set()
        for index in indexes:
            for log_time, at in index.records:
                channel, _, t_log, t_pub = struct.unpack_from("<HIQQ", data, at + 9)
                assert (channel, t_log, t_pub) == (index.channel_id, log_time, log_time)
                indexed.add(at)
            counts[index.channel_id] = counts.get(index.channel_id, 0) + len(index.records)
            times = [t for t, _ in index.records]
            assert times == sorted(times)
            assert chunk.message_start_time <= min(times) <= max(times) <= chunk.message_end_time
        assert indexed == starts  # each message indexed exactly once (offsets are distinct)
    with live["mcap"].open("rb") as f:
        reader = SeekingReader(f, validate_crcs=True)
        stats = reader.get_summary().statistics
        n = sum(1 for _ in reader.iter_messages())
    assert stats.message_count == n == sum(counts.values())
    assert dict(stats.channel_message_counts) == counts and stats.chunk_count == len(chunks)
    assert (stats.message_start_time, stats.message_end_time) == (0, 2499 * 1_000_000)


def test_mcap_block_of_poses_only_and_pose_after_the_last_step(
    header: RunHeader, tmp_path: Path
) -> None:
    """A block whose poses outrun its steps (a pose after the last step) and a block of poses
    alone (what a Recorder emits at close after the rows) are written, indexed and read back."""
    from mcap.reader import SeekingReader

    path = tmp_path / "poses.mcap"
    sink = McapSink(path)
    sink.open(header)
    rows = synthetic(header, 3)
    poses = synthetic_poses(5, len(header.body_names))
    ms = 1_000_000
    sink.write_block(
        Block(
            t_ns=np.arange(3) * ms, topics=rows,
            tf_t_ns=np.array([0, 2 * ms, 3 * ms]), tf_pose=poses[:3],
        )
    )  # fmt: skip
    n_bodies = len(header.body_names)
    sink.write_block(
        Block(
            t_ns=np.empty(0, np.int64),
            topics={t: np.empty((0, header.topic_width(t))) for t in header.topics},
            tf_t_ns=np.array([4 * ms, 5 * ms]), tf_pose=poses[3:].reshape(2, n_bodies, 7),
        )
    )  # fmt: skip
    sink.close("ok")
    run = read_run(path)
    assert not run.recovered and run.n_steps == 3
    np.testing.assert_array_equal(run.tf_t_ns, np.array([0, 2, 3, 4, 5]) * ms)
    np.testing.assert_array_equal(run.tf_pose, poses)
    for topic in rows:
        assert np.array_equal(bits(run.topics[topic]), bits(rows[topic]))
    with path.open("rb") as f:
        reader = SeekingReader(f, validate_crcs=True)
        order = [(c.topic, m.log_time) for _, c, m in reader.iter_messages(log_time_order=False)]
    # file order: each pose before the first step at or after it, the scene first
    assert order == [
        ("/scene", 0), ("/tf", 0), ("/monitor", 0), ("/control", 0),
        ("/monitor", ms), ("/control", ms), ("/tf", 2 * ms), ("/monitor", 2 * ms),
        ("/control", 2 * ms), ("/tf", 3 * ms), ("/tf", 4 * ms), ("/tf", 5 * ms),
    ]  # fmt: skip


def test_model_attachments_rebuild_the_model(live: dict, header: RunHeader) -> None:
    run = read_run(live["mcap"])
    assert run.header.model_xml == header.model_xml
    assert mujoco.MjSpec.from_string(run.header.model_xml).to_xml() == header.model_xml
    m_xml = mujoco.MjModel.from_xml_string(run.header.model_xml)
    m_bin = mujoco.MjModel.from_binary_path("m.mjb", {"m.mjb": run.header.model_mjb})
    for m in (m_xml, m_bin):
        assert (m.nbody, m.ngeom) == (4, 6)
        np.testing.assert_array_equal(m.geom_size, m_xml.geom_size)


_KILLED_WRITER = """
import sys, time
sys.path.insert(0, {tests!r})
import test_recording as T
from dualarm_sim.recording import McapSink, Recorder
h = T.make_header()
rows = T.synthetic(h, {n_total})
poses = T.synthetic_poses({n_total}, len(h.body_names))
rec = Recorder(h, [McapSink({path!r})], block_steps={block}, timestep=T.DT)
for i in range({n_total}):
    rec.append(i * 1_000_000, {{t: rows[t][i] for t in rows}})
    if rec.pose_due(i * 1_000_000):
        rec.append_pose(i * 1_000_000, poses[i])
print("ready", flush=True)
time.sleep(60)
"""


def test_killed_writer_is_recovered_to_last_block(tmp_path: Path, header: RunHeader) -> None:
    path, block, n_total = tmp_path / "killed.mcap", 500, 1750  # 3 blocks flushed, 250 steps lost
    script = _KILLED_WRITER.format(
        tests=str(Path(__file__).parent), n_total=n_total, path=str(path), block=block
    )
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None and proc.stdout.readline().strip() == "ready"
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL

    with pytest.raises(ValueError, match="incomplete"):
        read_run(path, recover=False)
    run = read_run(path)
    assert run.recovered and run.status is None
    assert run.n_steps == 3 * block and run.bytes_read <= run.bytes_total
    rows = synthetic(header, n_total)
    for topic in rows:
        assert np.array_equal(bits(run.topics[topic]), bits(rows[topic][: 3 * block]))
    np.testing.assert_array_equal(run.tf_t_ns, np.arange(0, 3 * block, 10) * 1_000_000)

    result = replay_to_rerun(path, save=tmp_path / "killed.rrd", spawn=False)
    assert result.recovered and result.n_steps == 3 * block
    assert result.sim_time_s == pytest.approx((3 * block - 1) * DT)
    assert "recovered" in result.summary()
    check = subprocess.run([*RERUN_CLI, "rrd", "verify", str(tmp_path / "killed.rrd")])
    assert check.returncode == 0


_KILLED_THREADED_WRITER = """
import sys, time
sys.path.insert(0, {tests!r})
import test_recording as T
from dualarm_sim.recording import McapSink, Recorder
h = T.make_header()
rows = T.synthetic(h, {n_total})
sink = McapSink({path!r}, threaded=True)
rec = Recorder(h, [sink], block_steps={block}, timestep=T.DT)
for i in range({n_total}):
    rec.append(i * 1_000_000, {{t: rows[t][i] for t in rows}})
deadline = time.monotonic() + 30
while sink.n_steps < {n_flushed} and time.monotonic() < deadline:
    time.sleep(0.01)  # the writer thread counts a block once it is flushed
print("ready", sink.n_steps, flush=True)
time.sleep(60)
"""


def test_killed_threaded_writer_keeps_every_flushed_block(
    tmp_path: Path, header: RunHeader
) -> None:
    """kill -9 with the off-thread writer: every block the thread reported flushed is in the
    file, an exact prefix (the thread flushes per block, as the synchronous sink does)."""
    path, block, n_total = tmp_path / "killed.mcap", 500, 1750
    script = _KILLED_THREADED_WRITER.format(
        tests=str(Path(__file__).parent), n_total=n_total, path=str(path), block=block,
        n_flushed=3 * block,
    )  # fmt: skip
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None and proc.stdout.readline().split() == ["ready", "1500"]
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(timeout=30)
    run = read_run(path)
    assert run.recovered and run.status is None and run.n_steps == 3 * block
    rows = synthetic(header, n_total)
    for topic in rows:
        assert np.array_equal(bits(run.topics[topic]), bits(rows[topic][: 3 * block]))


def test_mcap_cut_mid_chunk_keeps_an_exact_prefix(live: dict, tmp_path: Path) -> None:
    data = live["mcap"].read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.6)])
    run = read_run(cut)
    assert run.recovered and 0 < run.n_steps < 2500
    for topic, rows in live["rows"].items():
        assert np.array_equal(bits(run.topics[topic]), bits(rows[: run.n_steps]))
    # Rerun's own MCAP importer recovers the same file.
    from rerun.chunk import McapReader

    paths = {
        c.entity_path for c in McapReader(cut, timeline_type="duration_ns", recover=True).stream()
    }
    assert {"/monitor", "/control", "/tf"} <= paths


def test_mcap_ending_in_an_unpatched_chunk_length_is_recovered(live: dict, tmp_path: Path) -> None:
    """A kill can land while the writer's last chunk record still carries a placeholder
    length (it is patched when the chunk is finished): a record reaching far past the end of
    the file is an incomplete tail, not a read of 2^64 bytes."""
    data = live["mcap"].read_bytes()
    whole = read_run(live["mcap"])
    cut = tmp_path / "placeholder.mcap"
    prefix = data[: int(len(data) * 0.6)]
    end = read_run_prefix_end(cut, prefix)
    cut.write_bytes(prefix[:end] + b"\x06" + (2**64 - 1).to_bytes(8, "little") + b"\x00" * 64)
    run = read_run(cut)
    assert run.recovered and 0 < run.n_steps < whole.n_steps and run.bytes_read == end
    for topic, rows in live["rows"].items():
        assert np.array_equal(bits(run.topics[topic]), bits(rows[: run.n_steps]))


def read_run_prefix_end(path: Path, prefix: bytes) -> int:
    """Where the last complete record of ``prefix`` ends (written to ``path`` to read it)."""
    path.write_bytes(prefix)
    return read_run(path).bytes_read


# -- Rerun -----------------------------------------------------------------------------------


def _entity_paths(rrd: Path) -> set[str]:
    from rerun.chunk import RrdReader

    return {chunk.entity_path for chunk in RrdReader(rrd).stream()}


def _view_names(rrd: Path) -> set[str]:
    from rerun.chunk import RrdReader

    reader = RrdReader(rrd)
    (blueprint,) = reader.blueprints()
    names: set[str] = set()
    for chunk in reader.stream(store=blueprint):
        batch = chunk.to_record_batch()
        if "ViewBlueprint:display_name" in batch.schema.names:
            names.update(n for (n,) in batch.column("ViewBlueprint:display_name").to_pylist())
    return names


def test_rerun_live_and_replay_are_readable(live: dict, tmp_path: Path) -> None:
    replayed = tmp_path / "replay.rrd"
    result = replay_to_rerun(live["mcap"], save=replayed, spawn=False)
    assert not result.recovered and result.n_steps == 2500 and result.n_poses == 250
    for rrd in (live["rrd"], replayed):
        assert subprocess.run([*RERUN_CLI, "rrd", "verify", str(rrd)]).returncode == 0
        paths = _entity_paths(rrd)
        expected = {
            "/monitor/V",
            "/monitor/dVdt_predicted",
            "/control/sensor_force",
            "/control/pose_error_leader/position",
            "/control/pose_error_follower/rotation",
            "/control/tau",
            "/world/axes",
            "/world/leader\\/link",
            "/world/leader\\/link/leader\\/capsule",
            "/world/load/sensor",
            "/world/static_geoms/floor",
        }
        assert expected <= paths, expected - paths
        # Every promised view whose fields the synthetic header has: no `audited` field (no
        # residual-on-audited-steps view), no qvel (no joint-speed view).
        promised = {spec.name for _, specs in PLOT_TABS for spec in specs}
        missing = ("markers/residual_audited", "control/qvel")
        absent = {
            spec.name
            for _, specs in PLOT_TABS
            for spec in specs
            if any(e in spec.entities for e in missing)
        }
        assert absent and absent < promised
        assert _view_names(rrd) == {
            SCENE_VIEW,
            *(promised - absent),
            "run metadata",
            "run status",
            "events",
        }


def test_rerun_replay_is_identical_to_live(smooth: dict, tmp_path: Path) -> None:
    """Same chunks although the live run had 700-step blocks with poses running ahead."""
    replayed = tmp_path / "replay.rrd"
    replay_to_rerun(smooth["mcap"], save=replayed, spawn=False)
    compare = subprocess.run(
        [*RERUN_CLI, "rrd", "compare", "--unordered", str(smooth["rrd"]), str(replayed)],
        capture_output=True,
        text=True,
    )
    assert compare.returncode == 0, compare.stdout[-2000:] + compare.stderr[-2000:]


def test_rerun_columns_are_the_ones_rerun_builds() -> None:
    """The sink's prebuilt columns carry the descriptors and Arrow arrays (types, offsets,
    values: float64 scalars, float32 transforms) of Rerun's own ``.columns()`` builders."""
    import rerun as rr

    from dualarm_sim.recording.rerun_columns import ScalarColumns, TransformColumns

    rng = np.random.default_rng(3)
    scalars = ScalarColumns()
    for k in (1, 3, 6):
        values = rng.standard_normal((37, 24))[:, 5 : 5 + k]  # a strided slice, as in a block
        ours = scalars.column(values)
        (theirs,) = rr.Scalars.columns(scalars=values if k > 1 else values[:, 0])
        assert str(ours.component_descriptor()) == str(theirs.component_descriptor())
        assert ours.as_arrow_array().equals(theirs.as_arrow_array()), k
    pose = rng.standard_normal((11, 16, 7))
    ours_t = TransformColumns().columns(pose[:, 2, 0:3], pose[:, 2, 3:7])
    theirs_t = rr.Transform3D.columns(translation=pose[:, 2, 0:3], quaternion=pose[:, 2, 3:7])
    assert len(ours_t) == len(theirs_t) == 2
    for a, b in zip(ours_t, theirs_t, strict=True):
        assert str(a.component_descriptor()) == str(b.component_descriptor())
        assert a.as_arrow_array().equals(b.as_arrow_array())


def test_rerun_sink_needs_a_path_in_save_mode() -> None:
    with pytest.raises(ValueError, match="path"):
        RerunSink(mode="save")
    with pytest.raises(ValueError, match="mode"):
        RerunSink(mode="show", path="x.rrd")  # type: ignore[arg-type]


# -- report ----------------------------------------------------------------------------------


def test_report_png_is_written(smooth: dict, tmp_path: Path) -> None:
    import matplotlib.image

    png = make_report(smooth["mcap"], tmp_path / "report.png")
    assert png.stat().st_size > 20_000
    img = matplotlib.image.imread(png)
    assert img.shape[0] > 400 and img.shape[1] > 800
    assert len(np.unique(img.reshape(-1, img.shape[-1]), axis=0)) > 50  # lines, not a blank
