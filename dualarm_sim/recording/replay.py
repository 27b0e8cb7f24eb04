"""`replay_to_rerun`: rebuild the Rerun recording of a run from its MCAP alone.

The MCAP is decoded with `read_run` (which recovers a killed run's file) and fed, block by
block, to the same `RerunSink` the live run uses, so the replayed recording has the live one's
entities, geometry, blueprint and values; since the sink cuts chunks canonically, even the
chunks match (``rerun rrd compare`` passes for a cleanly closed run without NaN, which Rerun's
comparison holds unequal to itself).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .header import Block
from .mcap_read import RecordedRun, read_run
from .rerun_sink import RerunSink


@dataclass(frozen=True)
class ReplayResult:
    """What a replay recovered and wrote.

    Attributes:
        n_steps: recorded rows replayed: the states t_0 .. t_N, i.e. N + 1 for N physics
            steps (summary.json's ``steps`` is N).
        sim_time_s: simulation time of the last replayed step [s].
        n_poses: body-pose samples replayed.
        recovered: True if the MCAP was incomplete (killed run) and was read up to its last
            complete record.
        status: the run's close status, None if it never closed.
        rrd_path: the saved ``.rrd``, if any.
        wall_s: wall-clock duration of the replay [s].
    """

    n_steps: int
    sim_time_s: float
    n_poses: int
    recovered: bool
    status: str | None
    rrd_path: Path | None
    wall_s: float

    def summary(self) -> str:
        """One line for a log or the CLI."""
        state = "recovered from an incomplete file" if self.recovered else f"status {self.status}"
        return (
            f"replayed {max(self.n_steps - 1, 0)} physics steps ({self.n_steps} recorded states, "
            f"{self.sim_time_s:.3f} s sim time, "
            f"{self.n_poses} poses; {state}) in {self.wall_s:.2f} s"
        )


def blocks_from_run(run: RecordedRun, *, block_steps: int = 1000) -> list[Block]:
    """Split a decoded run into blocks of `block_steps` steps; each pose sample goes with the
    block whose time span holds it."""
    n = run.n_steps
    starts = list(range(0, n, block_steps)) or [0]
    blocks: list[Block] = []
    for b, i in enumerate(starts):
        j = min(i + block_steps, n)
        lo = -(2**63) if b == 0 else run.t_ns[i]
        hi = 2**63 - 1 if j >= n else run.t_ns[j]
        sel = (run.tf_t_ns >= lo) & (run.tf_t_ns < hi)
        blocks.append(
            Block(
                t_ns=run.t_ns[i:j],
                topics={t: a[i:j] for t, a in run.topics.items()},
                tf_t_ns=run.tf_t_ns[sel],
                tf_pose=run.tf_pose[sel],
            )
        )
    return blocks


def replay_to_rerun(
    mcap_path: str | Path,
    *,
    save: Path | None,
    spawn: bool,
    block_steps: int = 1000,
    application_id: str = "dualarm_sim",
) -> ReplayResult:
    """Decode `mcap_path` and send it to Rerun.

    Args:
        mcap_path: the run's ``.mcap`` (complete or from a killed run).
        save: write the recording to this ``.rrd``.
        spawn: also stream it to a newly spawned viewer.
        block_steps: steps per `send_columns` batch.
        application_id: Rerun application id (the live sink's default).
    """
    if save is None and not spawn:
        raise ValueError("replay_to_rerun needs save=<path> and/or spawn=True")
    start = time.perf_counter()
    run = read_run(mcap_path, recover=True)
    sinks: list[RerunSink] = []
    if save is not None:
        sinks.append(RerunSink(mode="save", path=save, application_id=application_id))
    if spawn:
        sinks.append(RerunSink(mode="spawn", application_id=application_id, drop_when_behind=False))
    for sink in sinks:
        sink.open(run.header)
    status = run.status
    if status is None:
        status = (
            f"incomplete: recovered {max(run.n_steps - 1, 0)} physics steps "
            f"({run.sim_time_s:.3f} s) "
            "from a run that did not close"
        )
    try:
        for block in blocks_from_run(run, block_steps=block_steps):
            for sink in sinks:
                sink.write_block(block)
    finally:
        for sink in sinks:
            sink.close(status)
    return ReplayResult(
        n_steps=run.n_steps,
        sim_time_s=run.sim_time_s,
        n_poses=int(np.asarray(run.tf_t_ns).shape[0]),
        recovered=run.recovered,
        status=run.status,
        rrd_path=Path(save) if save is not None else None,
        wall_s=time.perf_counter() - start,
    )
