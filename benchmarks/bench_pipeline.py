"""Per-step cost of the pipeline and the fixed costs of a run, side by side in one run.

    python benchmarks/bench_pipeline.py [--steps 10000] [--repeats 7] [--integrator RK4]

Rows, all on pp_hold's scene, each for the python and the compiled backend
(controller.backend; the compiled model drives the arms' actuators from the law plugin):
  raw mj_step          no callback, ctrl 0 (the python backend's model: plain motors), one
                       Python call per step; "C loop": the same stepped by the runner's C
                       block loop (no Python per step), the stricter baseline for the
                       block-stepped compiled runner rows
  law                  PP law: the Python control callback / the compiled plugin in mj_step
  law + monitor        + the energy monitor's evaluation of every post-step state (compiled:
                       its per-step quantities from the python scratch MjData, or "C monitor":
                       from the dualarm.monitor sensor plugin inside the step)
  runner, no sinks     runner.run with logging off (its stepping loop)
  runner + MCAP        + the MCAP sink (encoded and written on its writer thread)
  full pipeline        runner.run with MCAP + Rerun (save) sinks
The runner rows time runner.run's stepping loop plus its sinks' drain and close (what the
writer threads still had queued when the loop ended, Rerun's last chunk, the files' summary):
the default 10000 steps (the issue's 10-s run) keep the close's fixed part small per step.
The runner rows on the compiled backend use the C monitor and step whole blocks in C
(native/step_block.py); "[compiled, per-step loop]" rows run the same with the runner's
per-step Python loop (runner.run step_blocks=False, the reference), "[compiled, py monitor]"
rows the compiled law with the Python reference monitor (runner.run compiled_monitor=False).
"x raw" is us/step over raw mj_step's (median of per-round ratios, which a drifting machine
load affects less than the medians); "raw/x" its inverse (the fraction of raw speed).
Then the fixed costs of a 1-s pp_hold run with MCAP + Rerun (python backend; what a run
spends outside its step loop, median of repeats, ms and as a fraction of the 1-s step loop):
scene build, home IK, target reachability, monitor init, sink header and opens, sinks close
(drain + Rerun flush), the verdict's equilibrium search and Hessian, and report.png as
`dualarm run` draws it (from the report sink fed during the run) and as `dualarm report` does
(streamed from the MCAP).
The machines are shared and noisy: read the ratios, not the absolute numbers.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path
from typing import Any

import mujoco

import dualarm_sim.build as build
import dualarm_sim.runner as runner
import dualarm_sim.sinks as sinks_module
from dualarm_sim.build import setup_run
from dualarm_sim.controllers.execution import control_callback
from dualarm_sim.monitor import verdict
from dualarm_sim.monitor.energy_monitor import EnergyMonitor
from dualarm_sim.monitor.in_step import InStepObserver
from dualarm_sim.monitor.lyapunov import LyapunovForm
from dualarm_sim.native.step_block import BlockStepper
from dualarm_sim.recording import mcap_sink, recorder, report, rerun_sink
from dualarm_sim.recording.report_data import ReportData
from dualarm_sim.runner import QVEL_RUNAWAY, run
from dualarm_sim.scenario import load_scenario
from dualarm_sim.sinks import make_recorder

# (module or class, attribute, label): the fixed-cost stages, timed by wrapping them.
FIXED_STAGES: tuple[tuple[Any, str, str], ...] = (
    (build, "build_scene", "scene build (MJCF compile)"),
    (build, "home_frames", "home IK"),
    (build, "_check_targets_reachable", "target reachability"),
    (build, "initial_data", "initial state"),
    (runner, "EnergyMonitor", "monitor init"),
    (sinks_module, "run_header", "recording header (.mjb)"),
    (mcap_sink.McapSink, "open", "MCAP open (preamble, scene)"),
    (rerun_sink.RerunSink, "open", "Rerun open (blueprint, static)"),
    (recorder.Recorder, "close", "sinks close (drain, flush)"),
    (verdict, "potential_hessian", "equilibrium + Hessian"),
)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=10000)
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--integrator", default="RK4", choices=("Euler", "implicitfast", "RK4"))
    args = parser.parse_args()
    duration = args.steps * 1e-3
    scenarios = {
        b: load_scenario(
            "pp_hold",
            [f"run.duration={duration}", f"model.integrator={args.integrator}",
             f"controller.backend={b}"],
        )
        for b in ("python", "compiled")
    }  # fmt: skip

    # Each row: prepare() (untimed: setup_run, model compile) returns the timed stepping loop.
    def raw():
        setup = setup_run(scenarios["python"])

        def go() -> float:
            t0 = time.perf_counter()
            for _ in range(args.steps):
                mujoco.mj_step(setup.scene.model, setup.data)
            return time.perf_counter() - t0

        return go

    def law(backend: str, monitored: bool, c_monitor: bool = False):
        def prepare():
            setup = setup_run(scenarios[backend])
            callback = setup.controller if backend == "python" else None
            form = LyapunovForm("pp", setup.controller.gains, 1e4, 50.0, setup.home.p_G)
            monitor = EnergyMonitor(
                setup.scene, setup.controller, setup.controller.references, form,
                n_steps=args.steps, sampled=False,
            )  # fmt: skip
            model, data, step = setup.scene.model, setup.data, setup.stepper.step
            feed = InStepObserver.attach(monitor) if c_monitor else None
            observe = monitor.observe if feed is None else feed.observe

            def go() -> float:
                with control_callback(callback):
                    t0 = time.perf_counter()
                    if monitored:
                        observe(data, 0)
                    for k in range(args.steps):
                        step(model, data, k)
                        if monitored:
                            observe(data, k + 1)
                            monitor.ready()
                    if feed is not None:
                        feed.finish(data, args.steps, diverged=False)
                    return time.perf_counter() - t0

            return go

        return prepare

    def runner_loop(backend: str, rerun: str | None, c_monitor: bool = True, blocks: bool = True):
        def prepare():
            def go() -> float:
                """runner.run's stepping loop plus its sinks' drain and close: the sinks'
                threads may still hold queued blocks (and Rerun its last chunk) when the
                loop ends, and that work is the run's too."""
                closing = [0.0]

                def recorder(s: Any, d: Any) -> Any:
                    rec = make_recorder(s, d, rerun=rerun)
                    close = rec.close

                    def timed_close(status: str = "ok") -> None:
                        t0 = time.perf_counter()
                        close(status)
                        closing[0] += time.perf_counter() - t0

                    rec.close = timed_close
                    return rec

                with tempfile.TemporaryDirectory() as tmp:
                    result = run(
                        scenarios[backend], out_dir=Path(tmp),
                        sinks=None if rerun is None else recorder,
                        compiled_monitor=c_monitor, step_blocks=blocks,
                    )  # fmt: skip
                    return result.summary["wall_time_s"] + closing[0]

            return go

        return prepare

    def raw_c_loop():
        """Raw mj_step in a C loop (native/step_block.c on the plain model: mj_step, a qpos
        copy and the divergence test per step, no Python per step): the block-stepped
        runner's own baseline, stricter than the Python loop's."""
        setup = setup_run(scenarios["python"])
        m = setup.scene.model
        stepper = BlockStepper(m, slice(0, 0), None, capacity=500, qvel_runaway=QVEL_RUNAWAY)

        def go() -> float:
            t0 = time.perf_counter()
            done = 0
            while done < args.steps:
                done += stepper.step(m, setup.data, min(500, args.steps - done)).steps
            return time.perf_counter() - t0

        return go

    rows = [("raw mj_step", raw), ("raw mj_step, C loop", raw_c_loop)]
    rows += [(f"law [{b}]", law(b, False)) for b in ("python", "compiled")]
    rows += [(f"law + monitor [{b}]", law(b, True)) for b in ("python", "compiled")]
    rows += [("law + monitor [compiled, C monitor]", law("compiled", True, True))]
    loops = (
        ("runner, no sinks", None),
        ("runner + MCAP", "off"),
        ("full pipeline (MCAP+Rerun)", "save"),
    )
    for name, rerun in loops:
        rows += [(f"{name} [{b}]", runner_loop(b, rerun)) for b in ("python", "compiled")]
        rows += [(f"{name} [compiled, per-step loop]", runner_loop("compiled", rerun, True, False))]
        rows += [(f"{name} [compiled, py monitor]", runner_loop("compiled", rerun, False))]
    # Rounds: every row once per round, so a change of the machine's load hits all rows alike.
    samples: dict[str, list[float]] = {name: [] for name, _ in rows}
    for _ in range(args.repeats):
        for name, prepare in rows:
            samples[name].append(prepare()() / args.steps * 1e6)
    raw_us = samples["raw mj_step"]
    print(
        f"{args.integrator}, 1 ms, {args.steps} steps, median of {args.repeats} interleaved "
        f"rounds (ratios: median of the per-round ratios), mujoco {mujoco.__version__}"
    )
    print(f"{'':52s} {'us/step':>9s} {'x raw':>7s} {'raw/x':>7s}")
    for name, us in samples.items():
        ratio = statistics.median(u / r for u, r in zip(us, raw_us, strict=True))
        print(f"{name:52s} {statistics.median(us):9.1f} {ratio:7.2f} {1 / ratio:7.2f}")
    fixed_costs(args.integrator, args.repeats)


def _timed(fn: Callable[..., Any], label: str, times: dict[str, float]) -> Callable[..., Any]:
    def wrapper(*a: Any, **k: Any) -> Any:
        t0 = time.perf_counter()
        try:
            return fn(*a, **k)
        finally:
            times[label] += time.perf_counter() - t0

    return wrapper


def fixed_costs(integrator: str, repeats: int) -> None:
    """What a 1-s run with MCAP + Rerun spends outside its step loop, stage by stage."""
    scenario = load_scenario("pp_hold", ["run.duration=1", f"model.integrator={integrator}"])
    samples: dict[str, list[float]] = defaultdict(list)
    for rep in range(repeats + 1):  # the first warms the imports and caches, not counted
        times: dict[str, float] = defaultdict(float)
        saved = [(owner, attr, getattr(owner, attr)) for owner, attr, _ in FIXED_STAGES]
        for owner, attr, label in FIXED_STAGES:
            setattr(owner, attr, _timed(getattr(owner, attr), label, times))
        try:
            with tempfile.TemporaryDirectory() as tmp:
                t0 = time.perf_counter()
                data = ReportData(threaded=True)  # as dualarm run: fed the MCAP's blocks
                result = run(
                    scenario,
                    out_dir=Path(tmp) / "run",
                    sinks=lambda s, d, r=data: make_recorder(s, d, rerun="save", report=r),
                )
                t1 = time.perf_counter()
                report.write_report(data, Path(tmp) / "report.png", summary=result.summary)
                t2 = time.perf_counter()
                times["report.png (dualarm run)"] = t2 - t1
                report.make_report(Path(tmp) / "run" / "run.mcap", Path(tmp) / "report2.png")
                times["report.png (dualarm report)"] = time.perf_counter() - t2
        finally:
            for owner, attr, fn in saved:
                setattr(owner, attr, fn)
        loop = result.summary["wall_time_s"]
        times["step loop (1000 steps)"] = loop
        times["runner.run outside the loop"] = (t1 - t0) - loop
        if rep:
            for label, v in times.items():
                samples[label].append(v)
    loop = statistics.median(samples["step loop (1000 steps)"])
    print(f"\nfixed costs of a 1-s pp_hold run, MCAP + Rerun, median of {repeats}")
    print(f"{'':32s} {'ms':>9s} {'x loop':>7s}")
    for label in [lab for _, _, lab in FIXED_STAGES] + [
        "runner.run outside the loop",
        "report.png (dualarm run)",
        "report.png (dualarm report)",
        "step loop (1000 steps)",
    ]:
        ms = statistics.median(samples[label]) * 1e3
        print(f"{label:32s} {ms:9.1f} {ms / 1e3 / loop:7.2f}")


if __name__ == "__main__":
    main()
