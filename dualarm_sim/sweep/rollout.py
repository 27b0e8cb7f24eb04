"""Sweep points at engine speed: many points stepped by `mujoco.batch` threads, no Python
per step, then each point's summary computed from the stepped monitor rows.

A point can be rolled out when its law runs inside the step (compiled backend) and its
monitor reads the monitor sensor (no joint friction loss: the rows carry no constraint
force, so the runner observes such models on the Python path). Every execution mode is
rolled out: continuous or sampled (the digital controller, its hold and delay queue, lives in
the plugin state), one setpoint or a schedule of segments, fixed targets or a load path (the
plugin carries the setpoint along it itself).

A group of points is one persistent `mujoco.batch.Batch` (one model per point: the law
plugin re-reads its configuration per model; one MjData per point, so the integration state,
warm start included, persists between calls) started from each point's initial MjData
(`build.setup_run`). It is stepped in chunks whose ends are (a) the runner's hand-over
boundaries (every `BUFFER_ROWS` steps, monitor/in_step.py), (b) each point's segment starts
k_j = t_j / h, before which the segment's setpoint is written into the point's plugin state
(as `CompiledStepper.step` writes it before step k_j), and (c) each point's last step. After
each chunk the recorded monitor-sensor rows (row k = state k, read in step k) go to the
point's bounded `EnergyMonitor` through `observe_rows` in the runner's hand-overs (the same
rows, the same live plugin state, the same `ready` calls), and the audit statistics and a
load path's `TrackingRecord` are fed as the runner's ``emit`` feeds them. The last state is
evaluated on a scratch MjData from the point's own data (`final_row`), and the verdict and
summary are the runner's functions (`runner.monitor_for`, `runner.conclude`), so a rolled-out
point's summary equals `runner.run`'s bit for bit but ``wall_time_s`` (the group's stepping
time shared equally, plus the point's own monitor work).

Divergence is found in the recorded state after each step as `runner.divergence` finds it;
a point whose MuJoCo warning counters rose (which the runner sees at its step, and after
which MuJoCo resets the data) in the chunk it diverged in or before is re-run with
`runner.run`, as is a point that cannot be rolled out and every point of a group in which
MuJoCo raised an error.

Memory per group, bounded in run length: per point one MjData (~0.1 MB), the monitor's bounded
window (~1 MB), and two chunks of records (chunk j + 1 is stepped while chunk j is read),
each BUFFER_ROWS x (nsensordata + plugin state + nq + nv) float64 per point (~1.9 MB for the
two UR5e scene: 412 + 30 + 12 + 12 numbers per step); groups hold POINTS_PER_THREAD x threads
points (~15 MB of records for a group of four).
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any, TypeVar

import mujoco
import numpy as np
from mujoco import batch

from dualarm_sim.build import RunSetup, setup_run
from dualarm_sim.monitor.in_step import BUFFER_ROWS, final_row
from dualarm_sim.monitor.lyapunov import LyapunovForm
from dualarm_sim.monitor.statistics import AuditStatistics
from dualarm_sim.monitor.tracking import TrackingRecord
from dualarm_sim.monitor.verdict import audit_statistics
from dualarm_sim.native.backend import CompiledStepper
from dualarm_sim.native.monitor_mjcf import SensorLayout
from dualarm_sim.runner import (
    QVEL_RUNAWAY,
    conclude,
    divergence_reason,
    feed_statistics,
    monitor_for,
    run,
    sampling_of,
)
from dualarm_sim.scenario import Scenario

STATE_SPEC = mujoco.mjtState.mjSTATE_INTEGRATION  # a Batch row: physics, inputs, warm start
RECORD = ("sensordata", "plugin_state", "qpos", "qvel")  # after every step
POINTS_PER_THREAD = 2  # points per stepping thread in one group (memory: module docstring)
T = TypeVar("T")


def groups(items: list[T], threads: int, workers: int) -> list[list[T]]:
    """Items in groups of POINTS_PER_THREAD x threads, at least one group per worker."""
    size = max(1, min(POINTS_PER_THREAD * threads, -(-len(items) // max(workers, 1))))
    return [items[i : i + size] for i in range(0, len(items), size)]


def can_roll_out(setup: RunSetup) -> bool:
    """The point's whole closed loop is inside mj_step and its monitor reads the sensor rows."""
    return (
        setup.backend == "compiled"
        and isinstance(setup.stepper, CompiledStepper)
        and not setup.scene.model.dof_frictionloss.any()  # no constraint force in the rows
        and SensorLayout.of(setup.scene.model) is not None
    )


def _by_runner(scenario: Scenario) -> dict[str, Any]:
    """A point that cannot be rolled out: the runner, in memory (no files, bounded monitor)."""
    return run(scenario, write_files=False).summary


def roll_out(scenarios: Sequence[Scenario], nthread: int) -> list[dict[str, Any]]:
    """Summaries of the points (`runner.run`'s), stepped as one batch over ``nthread``
    threads where they can be (ScenarioError from a point's build propagates)."""
    return roll_out_setups([setup_run(s) for s in scenarios], nthread)


def roll_out_setups(setups: Sequence[RunSetup], nthread: int) -> list[dict[str, Any]]:
    """`roll_out` of points already built (each setup is stepped at most once)."""
    out: list[dict[str, Any] | None] = [None] * len(setups)
    batch_ids = [i for i, s in enumerate(setups) if can_roll_out(s) and s.n_steps >= 1]
    if batch_ids:
        rolled = _roll_out([setups[i] for i in batch_ids], nthread)
        for i, summary in zip(batch_ids, rolled, strict=True):
            out[i] = summary
    return [
        _by_runner(setups[i].scenario) if summary is None else summary
        for i, summary in enumerate(out)
    ]


class _Point:
    """One point's replay of the runner's monitor feed from batch records (`runner.run`'s
    observe / flush / emit / finish sequence, monitor/in_step.py's hand-overs)."""

    def __init__(self, setup: RunSetup) -> None:
        assert isinstance(setup.stepper, CompiledStepper)  # can_roll_out
        self.setup, self.stepper = setup, setup.stepper
        m = setup.scene.model
        self.model, self.h = m, float(m.opt.timestep)
        layout = SensorLayout.of(m)
        assert layout is not None  # can_roll_out
        self.layout = layout
        self.rows = slice(layout.adr, layout.adr + layout.dim)
        self.form: LyapunovForm
        self.form, self.monitor = monitor_for(setup, keep_series=False)
        self.sampled = self.monitor.sampled
        self.stats: AuditStatistics = audit_statistics(
            setup.scenario.model.integrator, self.h, n_planned=setup.n_steps + 1,
            sampling=sampling_of(setup),
        )  # fmt: skip
        path = setup.controller.references.path
        self.track = (
            None if path is None else TrackingRecord(path, setup.home.p_1, setup.home.R_1, self.h)
        )
        refs = setup.controller.references
        # steps before which the runner's stepper writes a setpoint: 0, then each new segment
        k = np.arange(setup.n_steps)
        seg = refs.index_at(k * self.h)
        self.writes = {0: int(seg[0]) if len(seg) else 0}
        for j in np.flatnonzero(np.diff(seg)) + 1:
            self.writes[int(j)] = int(seg[j])
        self.live = mujoco.MjData(m)  # the runner's live data at each hand-over: plugin state
        if self.sampled:  # where the held sample sits in the plugin state (stepper.seen)
            self.live.plugin_state[:] = np.arange(len(self.live.plugin_state))
            self.seen_at = self.stepper.seen(self.live).astype(int)
        self.buffer = np.zeros((BUFFER_ROWS, layout.dim))  # rows not handed over: states k0..
        self.seen = np.zeros((BUFFER_ROWS, 6))  # their held samples (sampled mode)
        self.n = 0  # rows in the buffer
        self.k0 = 0
        self.steps = 0  # steps taken and checked
        self.status = "completed"
        self.reason: str | None = None
        self.diverged_at: float | None = None
        self.q_final: np.ndarray | None = None
        self.done = False
        self.work = 0.0  # [s] this point's monitor work

    def initial_state(self) -> np.ndarray:
        """The integration state of step 0's start: the initial data with step 0's setpoint
        written (as `CompiledStepper.step` writes it at k = 0)."""
        s = self.setup
        sp = s.controller.references.setpoints[self.writes[0]]
        s.controller.set_time(0.0)
        self.stepper.write_setpoint(s.data, sp)
        x = np.zeros(mujoco.mj_stateSize(self.model, STATE_SPEC))
        mujoco.mj_getState(self.model, s.data, x, STATE_SPEC)
        return x

    def write_before(self, k: int, plugin_state: np.ndarray) -> None:
        """Before step k: the new segment's setpoint into ``plugin_state`` (the point's row)."""
        if k == 0 or k not in self.writes:
            return
        s = self.setup
        s.controller.set_time(k * self.h)
        self.live.plugin_state[:] = plugin_state
        self.stepper.write_setpoint(self.live, s.controller.references.setpoints[self.writes[k]])
        plugin_state[:] = self.live.plugin_state

    def take(self, k0: int, rec: dict[str, np.ndarray], i: int, n: int) -> None:
        """Steps k0 .. k0 + n - 1 of this point, from row i of the chunk's records (a chunk
        never crosses a hand-over boundary: `_roll_out` cuts there)."""
        t0 = time.perf_counter()
        qpos, qvel = rec["qpos"][i, :n], rec["qvel"][i, :n]
        speed = np.max(np.abs(qvel), axis=1)
        bad = ~(np.isfinite(speed) & np.isfinite(np.sum(qpos, axis=1))) | (speed > QVEL_RUNAWAY)
        stop = int(np.argmax(bad)) if bad.any() else n  # the diverging step (local), or n
        # normal steps: state k0 + j's row (read in step k0 + j); diverged: also its row
        m = stop + 1 if stop < n else n
        if self.n + m > BUFFER_ROWS:
            raise ValueError("a chunk crosses a hand-over boundary")
        ps = rec["plugin_state"][i]
        self.buffer[self.n : self.n + m] = rec["sensordata"][i, :m, self.rows]
        if self.sampled:  # the held sample after each step (the runner's pending_seen)
            self.seen[self.n : self.n + m] = ps[:m, self.seen_at]
        self.n += m
        self.steps = k0 + m
        if stop < n:  # diverged at step k0 + stop: its pre-step row, no final state
            self.status, self.diverged_at = "diverged", self.steps * self.h
            self.reason = divergence_reason(qpos[stop], qvel[stop])  # (warnings: re-run)
            self.q_final = qpos[stop].copy()
            self._hand_over(ps[stop])
            self.done = True
        elif self.n == BUFFER_ROWS:  # the runner's flush at a full buffer, then its emit
            self._hand_over(ps[n - 1])
            self._emit()
        self.work += time.perf_counter() - t0

    def _hand_over(self, plugin_state: np.ndarray) -> None:
        """The buffered rows to the monitor, with the live plugin state (`InStepObserver`)."""
        if not self.n:
            return
        self.live.plugin_state[:] = plugin_state
        k, n = self.k0, self.n
        self.monitor.observe_rows(self.buffer[:n], k, self.layout, self.live)
        if self.sampled:  # the runner's flush_seen: every observed state's held sample
            self.monitor.seen[self.monitor.local(range(k, k + n))] = self.seen[:n]
        self.n, self.k0 = 0, k + n

    def _emit(self) -> None:
        """The runner's ``emit`` without sinks: statistics and tracking of the final rows."""
        feed_statistics(self.monitor, self.monitor.ready(), self.stats, self.track)

    def finish(self, data: mujoco.MjData | None, share: float) -> dict[str, Any]:
        """The summary after the last step; ``data``: the point's data after it (completed)."""
        t0 = time.perf_counter()
        monitor = self.monitor
        if self.status == "completed":
            assert data is not None
            self._hand_over(data.plugin_state)
            scratch = mujoco.MjData(self.model)
            last = final_row(self.model, scratch, data, self.layout)
            monitor.observe_rows(last[None], self.steps, self.layout, data)
            self.q_final = data.qpos.copy()
        steps = self.steps
        if self.sampled and steps and steps < monitor.n_observed:  # as the runner's finish
            r = steps - monitor.base
            monitor.seen[r] = monitor.seen[r - 1]
        monitor.finish()
        self._emit()
        assert self.q_final is not None
        wall = share + self.work + time.perf_counter() - t0
        _, summary = conclude(
            self.setup, monitor, self.form, self.status, self.reason, self.diverged_at, steps,
            wall, self.q_final, monitor.seen if self.sampled else None, stats=self.stats,
            track=self.track,
        )  # fmt: skip
        return summary


def _roll_out(setups: list[RunSetup], nthread: int) -> list[dict[str, Any] | None]:
    """One batch for setups of one model signature; None for a point to re-run."""
    models = [s.scene.model for s in setups]
    m0 = models[0]
    sizes = {(m.nq, m.nv, m.nu, m.nsensordata, mujoco.mj_stateSize(m, STATE_SPEC)) for m in models}
    if len(sizes) != 1:  # a batch needs one data layout: one batch per signature
        return [_roll_out([s], nthread)[0] for s in setups]
    points = [_Point(s) for s in setups]
    b = batch.Batch(
        m0, nsim=len(points), nthread=max(1, min(nthread, len(points))), persistent=True
    )
    b.set_models(models)
    b.state[:] = np.array([p.initial_state() for p in points])
    plugin_state = b.bind("plugin_state")
    ends = {s.n_steps for s in setups}
    nstep = max(ends)
    marks = set(range(0, nstep, BUFFER_ROWS)) | ends
    for p in points:
        marks |= set(p.writes)
    cuts = sorted(c for c in marks if c <= nstep)
    stepping = 0.0
    warned = np.zeros(len(points), dtype=bool)

    def step(ids: list[int], n: int) -> tuple[dict[str, np.ndarray], np.ndarray, float]:
        """One chunk on the batch's threads (the GIL released); whose warnings rose in it."""
        before = b.warning[ids, :, 1].copy()
        t0 = time.perf_counter()
        rec = b.rollout(n, record=list(RECORD), ids=ids)
        return rec, np.any(b.warning[ids, :, 1] != before, axis=1), time.perf_counter() - t0

    def take(a: int, c: int, ids: list[int], rec: dict[str, np.ndarray], rose: np.ndarray) -> None:
        for r, i in enumerate(ids):
            p = points[i]
            if p.done:  # diverged in the chunk before (stepped on while that was read)
                continue
            if rose[r]:  # the runner stops at the warning's step: re-run it there
                warned[i], p.done = True, True
                continue
            p.take(a, rec, r, c - a)
            if p.steps == p.setup.n_steps:
                p.done = True

    # Chunk j + 1 steps on the batch's threads while this thread reads chunk j's records
    # (the monitor's numpy work): two chunks of records are alive at once.
    with ThreadPoolExecutor(max_workers=1) as pool:
        previous: tuple[int, int, list[int], Future[Any]] | None = None
        for a, c in [*itertools.pairwise(cuts), (nstep, nstep)]:
            done = previous[3].result() if previous is not None else None  # the batch is idle
            ids = [i for i, p in enumerate(points) if not p.done and a < p.setup.n_steps]
            for i in ids:
                if a in points[i].writes:
                    row = plugin_state[i].copy()
                    points[i].write_before(a, row)
                    plugin_state[i] = row
            future = pool.submit(step, ids, c - a) if ids else None
            if previous is not None and done is not None:
                rec, rose, dt = done
                stepping += dt
                take(previous[0], previous[1], previous[2], rec, rose)
            previous = None if future is None else (a, c, ids, future)
            if future is None and all(p.done for p in points):
                break
    return _finish(points, b, warned, stepping)


def _finish(
    points: list[_Point], b: batch.Batch, warned: np.ndarray, stepping: float
) -> list[dict[str, Any] | None]:
    share = stepping / len(points)
    out: list[dict[str, Any] | None] = []
    for i, p in enumerate(points):
        if warned[i] or not p.done:
            out.append(None)
            continue
        out.append(p.finish(b.get_data(i) if p.status == "completed" else None, share))
    return out
