"""The one place that steps the physics: scenario -> model -> in-step law -> monitor -> sinks.

`run` builds the scene and controller from a scenario (build.py), writes the resolved
scenario and the exact compiled model into the run directory first, then steps. After every
step the energy monitor observes the new state; each block of states it has processed goes to
the recorder as /monitor and /control rows (docs/ARCHITECTURE.md). Divergence (non-finite state, a
MuJoCo warning, runaway joint speed) ends the run with status "diverged"; Ctrl-C with
"interrupted"; both still write every file.
"""

from __future__ import annotations

import json
import signal
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

import dualarm_sim.paths as paths
from dualarm_sim.build import RunSetup, sensor_params, setup_run
from dualarm_sim.controllers.execution import SampledStepper, control_callback
from dualarm_sim.monitor.energy_monitor import MONITOR_FIELDS, EnergyMonitor, MonitorSeries
from dualarm_sim.monitor.in_step import BUFFER_ROWS, InStepObserver
from dualarm_sim.monitor.lyapunov import LyapunovForm
from dualarm_sim.monitor.preconditions import Sampling
from dualarm_sim.monitor.statistics import AuditStatistics
from dualarm_sim.monitor.tracking import TrackingRecord
from dualarm_sim.monitor.verdict import Verdict, audit_statistics, decide
from dualarm_sim.native import step_block
from dualarm_sim.native.backend import CompiledStepper
from dualarm_sim.native.step_block import BlockResult, BlockStepper
from dualarm_sim.rotation import rotation_vector
from dualarm_sim.scenario import Scenario, ScenarioError, scenario_to_toml
from dualarm_sim.version import __version__

# Files a run directory may hold; a directory holding any of them is not reused.
RUN_FILES = ("summary.json", "scenario.toml", "model.xml", "run.mcap", "run.rrd")
QVEL_RUNAWAY = 50.0  # [rad/s] a UR5e joint tops out near pi rad/s; 50 means the loop is lost

CONTROL_FIELDS: tuple[tuple[str, int], ...] = (
    ("pose_error_leader", 6),
    ("pose_error_follower", 6),
    ("wrench_leader", 6),
    ("wrench_follower", 6),
    ("sensor_force", 3),
    ("sensor_torque", 3),
    ("internal_force", 1),
    ("qpos", 12),
    ("qvel", 12),
    ("tau", 12),
    ("saturated", 12),
    ("sensor_wrench_seen", 6),  # the wrench the law acted on (sampled: after the sensor chain)
)


def versions() -> dict[str, str]:
    """Versions every output records: physics results depend on MuJoCo's."""
    return {
        "dualarm_sim_version": __version__,
        "mujoco_version": mujoco.__version__,
        "numpy_version": np.__version__,
    }


def default_run_dir(scenario_name: str) -> Path:
    """logs/<scenario>/<UTC time>/ (a suffix keeps two runs in the same second apart)."""
    stamp = datetime.now(UTC).strftime("%Y-%m-%dT%H-%M-%SZ")
    base = paths.logs_dir() / scenario_name / stamp
    candidate, n = base, 1
    while candidate.exists():
        candidate, n = base.with_name(f"{stamp}-{n}"), n + 1
    return candidate


@dataclass
class RunResult:
    """What a run produced: summary.json's content, its directory (None when the run wrote
    no files), the monitor, its series (one row per physics step) and the verdict."""

    summary: dict[str, Any]
    run_dir: Path | None
    monitor: EnergyMonitor
    setup: RunSetup
    series: MonitorSeries | None  # None unless run with keep_series=True
    verdict: Verdict


def control_rows(
    setup: RunSetup, monitor: EnergyMonitor, rows: range, seen: np.ndarray | None = None
) -> np.ndarray:
    """/control rows of the given states (in the monitor's window), CONTROL_FIELDS order,
    (n, 91).

    ``seen`` (window rows, 6) [N, N m]: per row of the monitor's window, the wrench the law's
    output in force was computed from (sampled mode: the sensor chain's output at the latest
    sample; `EnergyMonitor.seen`); None means the law sees the true F_s at every state
    (continuous mode).
    """
    sl = monitor.local(rows)
    sp = setup.controller.references.gather_at(monitor.segment[sl], monitor.t[sl])
    p, R = monitor.p[sl], monitor.R[sl]
    errors = []
    for i, (p_d, R_d) in enumerate(((sp.p_1d, sp.R_1d), (sp.p_2d, sp.R_2d))):
        errors.append(p[:, i] - p_d)
        errors.append(rotation_vector(R[:, i] @ np.swapaxes(R_d, -1, -2)))
    F_s = monitor.F_s[sl]
    u = R[:, 0, :, 2]  # load axis, leader to follower
    internal = np.sum(F_s[:, :3] * u, axis=1, keepdims=True)
    return np.concatenate(
        [
            *errors,
            monitor.W[sl, 0],
            monitor.W[sl, 1],
            F_s,
            internal,
            monitor.qpos[sl],
            monitor.qvel[sl],
            monitor.tau[sl],
            monitor.saturated_joint[sl].astype(float),
            F_s if seen is None else seen[sl],
        ],
        axis=1,
    )


def divergence(data: mujoco.MjData) -> str | None:
    """Why the state has diverged, or None: a MuJoCo warning (it would otherwise silently
    reset the state), a non-finite state, or a joint speed beyond QVEL_RUNAWAY (an unstable
    wrist spins at ~2400 rad/s without ever producing NaN, MUJOCO_NOTES). The one rule: the C
    block loop (native/src/step_block.c) and the sweep's rollout apply it to recorded states
    and word it with `divergence_reason`."""
    return divergence_reason(data.qpos, data.qvel, data.warning.number)


def divergence_reason(
    qpos: np.ndarray, qvel: np.ndarray, warnings: np.ndarray | None = None
) -> str | None:
    """`divergence` of a state given as qpos (nq,), qvel (nv,) and MuJoCo's warning counters
    (mjNWARNING,), None = none raised."""
    if warnings is not None and warnings.any():
        # (the enum's last member, mjNWARNING, is the count, not a warning)
        members = mujoco.mjtWarning.__members__.values()
        names = [w.name for w in members if int(w) < len(warnings) and warnings[int(w)]]
        return "MuJoCo warning: " + ", ".join(names)
    speed = float(np.max(np.abs(qvel)))  # NaN if any velocity is NaN
    if not (np.isfinite(speed) and np.isfinite(qpos.sum())):
        return "non-finite state"
    if speed > QVEL_RUNAWAY:
        return f"runaway joint speed > {QVEL_RUNAWAY} rad/s"
    return None


def feed_statistics(
    monitor: EnergyMonitor,
    rows: range,
    stats: AuditStatistics,
    track: TrackingRecord | None,
) -> None:
    """Hand the monitor's final rows (`ready`'s) to the audit statistics and, on a load path,
    the tracking record: what the runner and a rolled-out sweep point accumulate per block."""
    if not len(rows):
        return
    sl = monitor.local(rows)
    fields = {name: v[sl] for name, v in monitor.fields.items()}
    stats.feed(fields, monitor.audited[sl], monitor.speed[sl], monitor.p[sl], monitor.saturated[sl])
    if track is not None:  # moving targets: how the pair followed the load path
        F_s, R = monitor.F_s[sl], monitor.R[sl]
        internal = np.sum(F_s[:, :3] * R[:, 0, :, 2], axis=1)  # as /control
        track.add(monitor.t[sl], monitor.p[sl, 0], R[:, 0], internal)


def run(
    scenario: Scenario,
    *,
    out_dir: Path | None = None,
    sinks: Callable[[RunSetup, Path | None], Any] | None = None,
    progress: Callable[[int, int], None] | None = None,
    write_files: bool = True,
    compiled_monitor: bool = True,
    keep_series: bool = False,
    step_blocks: bool = True,
) -> RunResult:
    """Run one scenario to its end (or divergence, or Ctrl-C) and write its run directory.

    ``sinks(setup, run_dir)`` returns a recorder (with ``append_block``, ``pose_due``,
    ``poses_due``, ``append_pose``, ``close``; a `Recorder`) or None; rows reach it a block at
    a time.
    ``progress(step, n_steps)`` is called every 100 steps.
    ``write_files=False``: no run directory (``run_dir`` is None, ``out_dir`` must be None),
    nothing is written but what ``sinks`` write; the result is in memory.
    ``compiled_monitor``: feed the monitor from the monitor sensor plugin when the model has
    one (compiled backend; monitor/in_step.py); False = the Python reference path.
    ``keep_series``: the monitor keeps every state, so ``result.series`` and
    ``result.monitor.series()`` hold the whole run (memory ~1 kB per state); by default it
    keeps a bounded window, ``result.series`` is None, and the verdict is computed from
    statistics accumulated block by block (the same numbers, bit for bit).
    ``step_blocks``: with the compiled law and monitor, step whole blocks in C
    (native/step_block.py); False = one Python iteration per step (the reference, equal bit
    for bit).
    Raises ScenarioError before anything is written if the scenario cannot run or ``out_dir``
    already holds a run, is a file or lies under one.
    """
    if not write_files and out_dir is not None:
        raise ValueError("runner.run: out_dir given with write_files=False")
    setup = setup_run(scenario)
    scene, model, data = setup.scene, setup.scene.model, setup.data
    run_dir: Path | None = None
    if write_files:
        run_dir = default_run_dir(scenario.name) if out_dir is None else Path(out_dir)
        check_run_dir(run_dir)
        run_dir.mkdir(parents=True, exist_ok=True)
        (run_dir / "scenario.toml").write_text(scenario_to_toml(scenario))
        (run_dir / "model.xml").write_text(scene.xml)
    form, monitor = monitor_for(setup, keep_series=keep_series)
    sampled = monitor.sampled
    h = float(model.opt.timestep)
    sampling = sampling_of(setup)
    stats = audit_statistics(
        scenario.model.integrator, h, n_planned=setup.n_steps + 1, sampling=sampling
    )
    recorder = sinks(setup, run_dir) if sinks is not None else None
    # Sampled mode: the wrench each held output was computed from, per state (NaN: none yet),
    # kept in the monitor's window (monitor.seen: its rows follow the window's).
    held_sample: Callable[[], np.ndarray] | None = None  # chosen once, read every step
    if isinstance(setup.stepper, SampledStepper):
        python_stepper = setup.stepper
        held_sample = lambda: python_stepper.seen  # noqa: E731
    elif isinstance(setup.stepper, CompiledStepper) and setup.stepper.mode == "sampled":
        compiled_stepper = setup.stepper
        held_sample = lambda: compiled_stepper.seen(data)  # noqa: E731
    path = setup.controller.references.path
    track = None if path is None else TrackingRecord(path, setup.home.p_1, setup.home.R_1, h)

    # The monitor sensor's rows carry no constraint force; a friction loss is a constraint at
    # every state, so such models are observed on the Python path (joint limits are handled
    # per state, EnergyMonitor._rows_constraints).
    feed = (
        InStepObserver.attach(monitor)
        if compiled_monitor and not model.dof_frictionloss.any()
        else None
    )

    def observe(k: int) -> None:
        if feed is None:
            monitor.observe(data, k)
        else:
            feed.observe(data, k)
        if recorder is not None and recorder.pose_due(round(k * h * 1e9)):
            # the monitor's scratch data holds the kinematics of state k
            scratch = monitor.scratch if feed is None else feed.kinematics(data.qpos)
            recorder.append_pose(round(k * h * 1e9), _body_poses(scratch))

    # The held samples wait here until the monitor holds their state's row (the compiled
    # monitor's rows arrive a buffer at a time, monitor/in_step.py); every row is written
    # before `ready` can hand it out.
    # Runs of consecutive states: (first state, (m, 6) held samples).
    pending_seen: deque[tuple[int, np.ndarray]] = deque()

    def flush_seen() -> None:
        while pending_seen and pending_seen[0][0] < monitor.n_observed:
            j, values = pending_seen[0]
            upto = min(j + len(values), monitor.n_observed)
            monitor.seen[j - monitor.base : upto - monitor.base] = values[: upto - j]
            if upto < j + len(values):
                pending_seen[0] = (upto, values[upto - j :])
                break
            pending_seen.popleft()

    def emit() -> None:
        rows = monitor.ready()
        feed_statistics(monitor, rows, stats, track)
        if recorder is not None and len(rows):
            topics = {
                "/monitor": monitor.monitor_rows(rows),
                "/control": control_rows(setup, monitor, rows, monitor.seen if sampled else None),
            }
            # the same nanosecond grid as round(j * h * 1e9) per step
            t_ns = np.rint(np.arange(rows.start, rows.stop) * h * 1e9).astype(np.int64)
            recorder.append_block(t_ns, topics)

    status, reason, diverged_at, steps = "completed", None, None, 0
    stepper = setup.stepper
    # The compiled closed loop and monitor feed need no Python per step: whole blocks of
    # steps in C (native/step_block.py); the per-step loop below is the reference.
    blocks = (
        BlockStepper(
            model, feed.rows, stepper.held_slice if stepper.mode == "sampled" else None,
            capacity=BUFFER_ROWS, qvel_runaway=QVEL_RUNAWAY,
        )
        if step_blocks and feed is not None and isinstance(stepper, CompiledStepper)
        and step_block.available()
        else None
    )  # fmt: skip

    def block_length(k: int) -> int:
        """Steps of the block from step k: up to where the monitor feed's buffer fills (it is
        handed over where the per-step loop hands it over), the next progress call and the
        setpoint's next change."""
        assert feed is not None
        n = min(feed.room, setup.n_steps - k)
        if progress is not None:  # it is called every 100 steps (a Ctrl-C lands there)
            n = min(n, 100 - k % 100)
        references = setup.controller.references
        if len(references.times) > 1:
            segment = references.index_at(np.arange(k, k + n) * h)
            switch = np.flatnonzero(segment != segment[0])
            n = int(switch[0]) if switch.size else n
        return n

    def take_block(k: int, result: BlockResult, n: int) -> None:
        """What the per-step loop's observe() takes after steps k .. k + n - 1: the rows
        of states k .. k + n - 1 and the body poses of states k + 1 .. k + n."""
        assert feed is not None
        feed.observe_block(data, result.rows[:n], k)
        if recorder is not None:
            # states k + 1 .. k + n on observe()'s grid (round: half to even, as np.rint)
            t_ns = np.rint(np.arange(k + 1, k + n + 1) * h * 1e9).astype(np.int64)
            for i in recorder.poses_due(t_ns):
                recorder.append_pose(int(t_ns[i]), _body_poses(feed.kinematics(result.qpos[i])))

    t0 = time.perf_counter()
    wall = 0.0
    try:
        # Sampled mode runs with no callback installed: a foreign one would overwrite the hold.
        # The compiled backend's law is inside the model (an engine plugin): no callback.
        in_step = stepper.mode == "continuous" and setup.backend == "python"
        with control_callback(setup.controller if in_step else None), DeferredInterrupt() as ctrl_c:
            observe(0)
            t0 = time.perf_counter()
            k = 0
            while blocks is not None and k < setup.n_steps:
                assert isinstance(stepper, CompiledStepper)
                setup.controller.set_time(k * h)
                stepper.prepare(data, k)
                result = blocks.step(model, data, block_length(k))
                if result.held is not None:  # state j's held sample, taken in step j if due
                    pending_seen.append((k, result.held.copy()))
                steps = k + result.steps
                if result.why:  # the last step diverged: its state is not observed
                    take_block(k, result, result.steps - 1)
                    reason = divergence(data) or step_block.WHY[result.why]
                    status, diverged_at = "diverged", steps * h
                    break
                take_block(k, result, result.steps)
                flush_seen()
                emit()
                if progress is not None and steps % 100 == 0:
                    progress(steps, setup.n_steps)
                ctrl_c.check()
                k = steps
            if steps:
                setup.controller.set_time((steps - 1) * h)  # as the per-step loop leaves it
            for k in range(setup.n_steps if blocks is None else 0):
                setup.controller.set_time(k * h)
                stepper.step(model, data, k)
                if held_sample is not None:  # state k's held sample (taken in step k if due)
                    pending_seen.append((k, held_sample()[None]))
                steps = k + 1
                reason = divergence(data)
                if reason is not None:
                    status, diverged_at = "diverged", steps * h
                    break
                observe(steps)
                flush_seen()
                emit()
                if progress is not None and steps % 100 == 0:
                    progress(steps, setup.n_steps)
                ctrl_c.check()
            wall = time.perf_counter() - t0
    except KeyboardInterrupt:
        status = "interrupted"
        wall = time.perf_counter() - t0
    finally:
        if feed is not None:
            feed.finish(data, steps, diverged=status == "diverged")
        flush_seen()
        if sampled and steps and steps < monitor.n_observed:  # (a diverged last state: not)
            r = steps - monitor.base  # the last state still holds the last sample
            monitor.seen[r] = monitor.seen[r - 1]
        monitor.finish()
        emit()
        if recorder is not None:
            recorder.close(status)
    verdict, summary = conclude(
        setup, monitor, form, status, reason, diverged_at, steps, wall, data.qpos.copy(),
        monitor.seen if sampled else None, stats=stats, track=track,
    )  # fmt: skip
    series = monitor.series() if keep_series else None
    if run_dir is not None:
        (run_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    if progress is not None:
        progress(steps, setup.n_steps)
    return RunResult(summary, run_dir, monitor, setup, series, verdict)


class DeferredInterrupt:
    """Ctrl-C (SIGINT) during the stepping loop ends the run at the next step or block
    boundary, where every state stepped so far has been observed (`check` raises
    KeyboardInterrupt there): the default handler would raise wherever the main thread is,
    e.g. right after a C block returned, before its states were taken, leaving the data ahead
    of the recorded steps. A second Ctrl-C interrupts at once. Installed only over Python's
    default handler, in the main thread; elsewhere `check` never raises."""

    def __init__(self) -> None:
        self.pending = False
        self._installed = False

    def __enter__(self) -> DeferredInterrupt:
        if (
            threading.current_thread() is threading.main_thread()
            and signal.getsignal(signal.SIGINT) is signal.default_int_handler
        ):
            signal.signal(signal.SIGINT, self._handle)
            self._installed = True
        return self

    def _handle(self, signum: int, frame: Any) -> None:
        if self.pending:
            raise KeyboardInterrupt
        self.pending = True

    def check(self) -> None:
        if self.pending:
            self.pending = False
            raise KeyboardInterrupt

    def __exit__(self, exc_type: object, *exc: object) -> None:
        if self._installed:
            signal.signal(signal.SIGINT, signal.default_int_handler)
            self._installed = False
        if self.pending and exc_type is None:  # a Ctrl-C after the last check: not lost
            self.pending = False
            raise KeyboardInterrupt


def monitor_for(setup: RunSetup, *, keep_series: bool) -> tuple[LyapunovForm, EnergyMonitor]:
    """The Lyapunov form the controller's strategy audits (THEORY 4) and the energy monitor
    of a run of ``setup``: one construction for the runner and rolled-out sweep points."""
    scene = setup.scene
    form = LyapunovForm(
        strategy=setup.controller.lyapunov,
        gains=setup.controller.gains,
        ks=scene.params.ks,
        kr=scene.params.kr,
        p_G_home=setup.home.p_G,
    )
    monitor = EnergyMonitor(
        scene, setup.controller, setup.controller.references, form,
        n_steps=setup.n_steps, sampled=setup.stepper.mode == "sampled", keep_series=keep_series,
    )  # fmt: skip
    return form, monitor


def conclude(
    setup: RunSetup,
    monitor: EnergyMonitor,
    form: LyapunovForm,
    status: str,
    reason: str | None,
    diverged_at: float | None,
    steps: int,
    wall: float,
    q_final: np.ndarray,
    seen: np.ndarray | None = None,
    *,
    stats: AuditStatistics | None = None,
    track: TrackingRecord | None = None,
) -> tuple[Verdict, dict[str, Any]]:
    """The verdict and the summary of a finished run (the monitor finished and read), from
    the runner or from a rolled-out sweep point (sweep/rollout.py): one definition of both.
    ``stats``: the statistics accumulated block by block (a bounded monitor); None = from the
    monitor's whole series (``keep_series``). ``track``: a load path's tracking record."""
    scene, h = setup.scene, float(setup.scene.model.opt.timestep)
    verdict = decide(
        monitor.series() if stats is None else stats,
        form=form,
        scene=scene,
        final_setpoint=setup.controller.references.setpoint_at(steps * h),
        q_final=q_final,
        q_home=scene.q_home,
        integrator=setup.scenario.model.integrator,
        diverged=status == "diverged",
        sampling=sampling_of(setup),
    )
    summary = _summary(
        setup, monitor, verdict, status, reason, diverged_at, steps, wall, seen, track
    )
    return verdict, summary


def check_run_dir(run_dir: Path) -> None:
    """Refuse (ScenarioError "--out") a run directory that already holds a run, is a file,
    or lies under a file; nothing is created."""
    paths.refuse_file_in_path(run_dir, "--out")
    held = [name for name in RUN_FILES if (run_dir / name).exists()]
    if held:
        raise ScenarioError(
            "--out",
            f"--out {run_dir}: already holds a run ({', '.join(held)}); choose a new directory",
        )


def sampling_of(setup: RunSetup) -> Sampling | None:
    """The digital controller's timing and memory, for the verdict; None in continuous mode."""
    stepper = setup.stepper
    if not isinstance(stepper, SampledStepper | CompiledStepper) or stepper.mode != "sampled":
        return None
    sensor = sensor_params(setup.scenario)  # the chain either backend runs
    memory = sensor is not None and (sensor.filter_hz > 0 or sensor.delay_samples > 0)
    return Sampling(stepper.period_steps, stepper.delay_steps, bool(memory))


def _body_poses(data: mujoco.MjData) -> np.ndarray:
    """World poses of every body but the world, (nbody - 1, 7): position [m], quat wxyz.

    Called with the monitor's scratch MjData, whose kinematics are those of the state just
    observed (after mj_step, the main data's kinematics are left from inside the step: the
    pre-step state for Euler/implicitfast, RK4's last stage for RK4).
    """
    return np.concatenate([data.xpos[1:], data.xquat[1:]], axis=1)


def _summary(
    setup: RunSetup,
    monitor: EnergyMonitor,
    verdict: Verdict,
    status: str,
    reason: str | None,
    diverged_at: float | None,
    steps: int,
    wall: float,
    seen: np.ndarray | None,
    track: TrackingRecord | None,
) -> dict[str, Any]:
    sc = setup.scenario
    k = monitor.n_observed - 1
    row = control_rows(setup, monitor, range(k, k + 1), seen)[0]
    saturated_steps = monitor.n_saturated
    offsets, o = {}, 0
    for name, width in CONTROL_FIELDS:
        offsets[name] = slice(o, o + width)
        o += width
    extra: dict[str, Any] = {}
    if track is not None:
        extra["tracking"] = track.figures()
    jumps = [{"t_s": float(t), "dV_J": float(dV)} for t, dV in monitor.setpoint_jumps if dV != 0.0]
    return {
        "scenario": sc.name,
        "verdict": verdict.verdict,
        "stability": verdict.stability,
        "status": status,
        "strategy": sc.controller.strategy,
        "mode": sc.controller.mode,
        "backend": setup.backend,
        "backend_reason": setup.backend_reason,
        "integrator": sc.model.integrator,
        "timestep": sc.model.timestep,
        "steps": steps,
        "sim_time_s": steps * sc.model.timestep,
        "wall_time_s": wall,
        "diverged_at_s": diverged_at,
        "divergence_reason": reason,
        "final_sensor_force_N": row[offsets["sensor_force"]].tolist(),
        "final_sensor_torque_Nm": row[offsets["sensor_torque"]].tolist(),
        "final_internal_force_N": float(row[offsets["internal_force"]][0]),
        "final_position_error_m": {
            "leader": float(np.linalg.norm(row[offsets["pose_error_leader"]][:3])),
            "follower": float(np.linalg.norm(row[offsets["pose_error_follower"]][:3])),
        },
        "saturated_steps": saturated_steps,
        "setpoint_jumps": jumps,
        **extra,
        **{k: v for k, v in verdict.as_dict().items() if k not in ("verdict", "stability")},
        "monitor_fields": [name for name, _ in MONITOR_FIELDS],
        **versions(),
    }
