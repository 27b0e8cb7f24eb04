"""Sweep points at engine speed: many points stepped by `mujoco.rollout` threads, no Python
per step, then each point's summary computed from the rolled-out monitor rows.

A point can be rolled out when its law runs inside the step (compiled backend) and its
setpoint never changes (one reference segment: the runner rewrites the plugin's setpoint at
segment boundaries, which a rollout cannot). Each group of points is one rollout call over
a model list (one model per point: the law plugin re-reads its configuration per model) from
each point's own initial MjData (`build.setup_run`). The monitor sensor's rows (state k's
after step k, monitor/in_step.py) feed `EnergyMonitor.observe_rows`; the last state is
evaluated once more on a scratch MjData, and the verdict and summary are the runner's own
functions, so a rolled-out point's summary equals `runner.run`'s bit for bit (but
``wall_time_s``: the group's rollout time shared equally, plus the point's own monitor
work). Divergence is found in the rows as `runner.divergence` finds it step by step; a
group in which MuJoCo raised any warning (which the runner would see at its step, and
which may reset the data) is re-run point by point with `runner.run`, as is any point that
cannot be rolled out.

Memory: one group holds its points' rows, nthread x n_steps x dim float64 (dim ~ 400 numbers
for the two UR5e scene: ~3 MB per simulated second per point at 1 ms).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any, TypeVar

import mujoco
import numpy as np
from mujoco import rollout

from dualarm_sim.build import RunSetup, setup_run
from dualarm_sim.monitor.in_step import final_row
from dualarm_sim.native.monitor_mjcf import SensorLayout
from dualarm_sim.runner import QVEL_RUNAWAY, conclude, divergence, monitor_for, run
from dualarm_sim.scenario import Scenario

STATE_SPEC = mujoco.mjtState.mjSTATE_FULLPHYSICS
POINTS_PER_THREAD = 2  # points per rollout thread in one group (memory: module docstring)
T = TypeVar("T")


def groups(items: list[T], threads: int, workers: int) -> list[list[T]]:
    """Items in groups of POINTS_PER_THREAD x threads, at least one group per worker."""
    size = max(1, min(POINTS_PER_THREAD * threads, -(-len(items) // max(workers, 1))))
    return [items[i : i + size] for i in range(0, len(items), size)]


def can_roll_out(setup: RunSetup) -> bool:
    """The point's whole closed loop is inside mj_step: compiled law, one setpoint."""
    return (
        setup.backend == "compiled"
        and setup.stepper.mode == "continuous"  # sampled: the runner logs the held sample
        and len(setup.controller.references.times) == 1
        and not setup.controller.references.path  # moving targets: python backend anyway
        and not setup.scene.model.dof_frictionloss.any()  # no constraint force in the rows
        and SensorLayout.of(setup.scene.model) is not None
    )


def _by_runner(scenario: Scenario) -> dict[str, Any]:
    """A point that cannot be rolled out: the runner, in memory (no files, bounded monitor)."""
    return run(scenario, write_files=False).summary


def roll_out(scenarios: Sequence[Scenario], nthread: int) -> list[dict[str, Any]]:
    """Summaries of the points (`runner.run`'s), stepped as one rollout over ``nthread``
    threads where they can be (ScenarioError from a point's build propagates)."""
    return roll_out_setups([setup_run(s) for s in scenarios], nthread)


def roll_out_setups(setups: Sequence[RunSetup], nthread: int) -> list[dict[str, Any]]:
    """`roll_out` of points already built (each setup is stepped at most once)."""
    out: list[dict[str, Any] | None] = [None] * len(setups)
    batch = [i for i, s in enumerate(setups) if can_roll_out(s) and s.n_steps >= 1]
    if batch:
        for i, summary in zip(batch, _roll_out([setups[i] for i in batch], nthread), strict=True):
            out[i] = summary
    return [
        _by_runner(setups[i].scenario) if summary is None else summary
        for i, summary in enumerate(out)
    ]


def _roll_out(setups: list[RunSetup], nthread: int) -> list[dict[str, Any] | None]:
    """One rollout call for setups of one model signature; None for a point to re-run."""
    models = [s.scene.model for s in setups]
    m0 = models[0]
    sizes = {(m.nq, m.nv, m.nu, m.nsensordata, mujoco.mj_stateSize(m, STATE_SPEC)) for m in models}
    if len(sizes) != 1:  # rollout needs one size signature: run them one signature each
        return [_roll_out([s], nthread)[0] for s in setups]
    nstep = max(s.n_steps for s in setups)
    states = np.zeros((len(setups), mujoco.mj_stateSize(m0, STATE_SPEC)))
    for i, s in enumerate(setups):
        assert hasattr(s.stepper, "write_setpoint")  # a CompiledStepper (can_roll_out)
        s.stepper.write_setpoint(s.data, s.controller.setpoint)  # as its step 0 does
        mujoco.mj_getState(s.scene.model, s.data, states[i], STATE_SPEC)
    datas = [mujoco.MjData(m0) for _ in range(max(1, min(nthread, len(setups))))]
    t0 = time.perf_counter()
    state, sensordata = rollout.rollout(
        models,
        datas,
        states,
        control=np.array([s.data.ctrl for s in setups])[:, None, :],
        initial_warmstart=np.array([s.data.qacc_warmstart for s in setups]),
        nstep=nstep,
    )
    share = (time.perf_counter() - t0) / len(setups)
    if any(d.warning.number.any() for d in datas):
        return [None] * len(setups)  # the runner sees each warning at its step
    return [_summarise(s, state[i], sensordata[i], states[i], share) for i, s in enumerate(setups)]


def _summarise(
    setup: RunSetup, state: np.ndarray, rows: np.ndarray, x0: np.ndarray, wall: float
) -> dict[str, Any]:
    """The point's summary from its rollout: state (nstep, nstate) after each step, rows
    (nstep, nsensordata) the monitor sensor's (row k = state k)."""
    t0 = time.perf_counter()
    m = setup.scene.model
    layout = SensorLayout.of(m)
    assert layout is not None
    n = setup.n_steps
    rows = rows[:n, layout.adr : layout.adr + layout.dim]
    a, b = mujoco.MjData(m), mujoco.MjData(m)
    # The state after step n (never the start of a step): its row from a scratch evaluation,
    # with the actuator force of step n - 1's first forward pass.
    mujoco.mj_setState(m, a, state[n - 2] if n >= 2 else x0, STATE_SPEC)
    mujoco.mj_forward(m, a)
    mujoco.mj_setState(m, b, state[n - 1], STATE_SPEC)
    b.actuator_force[:] = a.actuator_force
    last = final_row(m, a, b, layout)
    qv = layout.fields["qvel"]
    post = np.concatenate([rows[1:], last[None]])  # state after step j = 1..n
    speed = np.max(np.abs(post[:, qv]), axis=1)
    qsum = np.sum(post[:, layout.fields["qpos"]], axis=1)
    bad = ~(np.isfinite(speed) & np.isfinite(qsum)) | (speed > QVEL_RUNAWAY)
    status, reason, diverged_at, steps = "completed", None, None, n
    q_final = b.qpos.copy()
    h = float(m.opt.timestep)
    if bad.any():
        steps = int(np.argmax(bad)) + 1
        a.qpos[:] = post[steps - 1, layout.fields["qpos"]]
        a.qvel[:] = post[steps - 1, qv]
        a.warning.number[:] = 0
        reason = divergence(a)
        status, diverged_at, q_final = "diverged", steps * h, a.qpos.copy()
    # the whole series (keep_series): the rows arrive at once, not a block at a time
    form, monitor = monitor_for(setup, keep_series=True)
    monitor.observe_rows(rows[:steps], 0, layout)
    if status == "completed":
        monitor.observe_rows(last[None], n, layout)
    monitor.finish()
    monitor.ready()
    wall += time.perf_counter() - t0
    _, summary = conclude(setup, monitor, form, status, reason, diverged_at, steps, wall, q_final)
    return summary
