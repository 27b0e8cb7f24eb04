"""Per-step cost of the pipeline, side by side in one run (medians of repeats, us/step).

    python benchmarks/bench_pipeline.py [--steps 2000] [--repeats 7] [--integrator RK4]

Rows, all on pp_hold's scene, each for the python and the compiled backend
(controller.backend; the compiled model drives the arms' actuators from the law plugin):
  raw mj_step          no callback, ctrl 0 (the python backend's model: plain motors)
  law                  PP law: the Python control callback / the compiled plugin in mj_step
  law + monitor        + the energy monitor's evaluation of every post-step state (compiled:
                       its per-step quantities from the python scratch MjData, or "C monitor":
                       from the dualarm.monitor sensor plugin inside the step)
  runner, no sinks     runner.run with logging off (its stepping loop only)
  full pipeline        runner.run with MCAP + Rerun (save) sinks (its stepping loop only)
The runner rows on the compiled backend use the C monitor; "[compiled, py monitor]" rows
run the compiled law with the Python reference monitor (runner.run compiled_monitor=False).
"x raw" is us/step over raw mj_step's (median of per-round ratios, which a drifting machine
load affects less than the medians); "raw/x" its inverse (the fraction of raw speed).
The machines are shared and noisy: read the ratios, not the absolute numbers.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import mujoco

from dualarm_sim.build import setup_run
from dualarm_sim.controllers.execution import control_callback
from dualarm_sim.monitor.energy_monitor import EnergyMonitor
from dualarm_sim.monitor.in_step import InStepObserver
from dualarm_sim.monitor.lyapunov import LyapunovForm
from dualarm_sim.runner import run
from dualarm_sim.scenario import load_scenario
from dualarm_sim.sinks import make_recorder


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=2000)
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

    def runner_loop(backend: str, sinks: bool, c_monitor: bool = True):
        def prepare():
            def go() -> float:  # runner.run's own wall time: its stepping loop only
                with tempfile.TemporaryDirectory() as tmp:
                    recorder = (lambda s, d: make_recorder(s, d, rerun="save")) if sinks else None
                    result = run(
                        scenarios[backend], out_dir=Path(tmp), sinks=recorder,
                        compiled_monitor=c_monitor,
                    )  # fmt: skip
                    return result.summary["wall_time_s"]

            return go

        return prepare

    rows = [("raw mj_step", raw)]
    rows += [(f"law [{b}]", law(b, False)) for b in ("python", "compiled")]
    rows += [(f"law + monitor [{b}]", law(b, True)) for b in ("python", "compiled")]
    rows += [("law + monitor [compiled, C monitor]", law("compiled", True, True))]
    for name, sinks in (("runner, no sinks", False), ("full pipeline (MCAP+Rerun)", True)):
        rows += [(f"{name} [{b}]", runner_loop(b, sinks)) for b in ("python", "compiled")]
        rows += [(f"{name} [compiled, py monitor]", runner_loop("compiled", sinks, False))]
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
    print(f"{'':40s} {'us/step':>9s} {'x raw':>7s} {'raw/x':>7s}")
    for name, us in samples.items():
        ratio = statistics.median(u / r for u, r in zip(us, raw_us, strict=True))
        print(f"{name:40s} {statistics.median(us):9.1f} {ratio:7.2f} {1 / ratio:7.2f}")


if __name__ == "__main__":
    main()
