"""Per-step cost of the pipeline, side by side in one run (medians of repeats, us/step).

    python benchmarks/bench_pipeline.py [--steps 2000] [--repeats 5] [--integrator RK4]

Rows, all on pp_hold's scene, each for the python and the compiled backend
(controller.backend; the compiled model drives the arms' actuators from the law plugin):
  raw mj_step          no callback, ctrl 0 (the python backend's model: plain motors)
  law                  PP law: the Python control callback / the compiled plugin in mj_step
  law + monitor        + the energy monitor's evaluation of every post-step state
  runner, no sinks     runner.run with logging off (its stepping loop only)
  full pipeline        runner.run with MCAP + Rerun (save) sinks (its stepping loop only)
"x raw" is us/step over raw mj_step's; "raw/x" its inverse (the fraction of raw speed).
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
from dualarm_sim.monitor.lyapunov import LyapunovForm
from dualarm_sim.runner import run
from dualarm_sim.scenario import load_scenario
from dualarm_sim.sinks import make_recorder


def _time(fn, repeats: int, steps: int) -> float:
    samples = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        samples.append((time.perf_counter() - t0) / steps * 1e6)
    return statistics.median(samples)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--repeats", type=int, default=5)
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

    def raw() -> None:
        setup = setup_run(scenarios["python"])
        for _ in range(args.steps):
            mujoco.mj_step(setup.scene.model, setup.data)

    def law(backend: str, monitored: bool):
        def go() -> None:
            setup = setup_run(scenarios[backend])
            callback = setup.controller if backend == "python" else None
            form = LyapunovForm("pp", setup.controller.gains, 1e4, 50.0, setup.home.p_G)
            monitor = EnergyMonitor(
                setup.scene, setup.controller, setup.controller.references, form,
                n_steps=args.steps, sampled=False,
            )  # fmt: skip
            model, data = setup.scene.model, setup.data
            with control_callback(callback):
                if monitored:
                    monitor.observe(data, 0)
                for k in range(args.steps):
                    setup.stepper.step(model, data, k)
                    if monitored:
                        monitor.observe(data, k + 1)
                        monitor.ready()

        return go

    def runner_loop(backend: str, sinks: bool):
        def go() -> float:
            with tempfile.TemporaryDirectory() as tmp:
                recorder = (lambda s, d: make_recorder(s, d, rerun="save")) if sinks else None
                result = run(scenarios[backend], out_dir=Path(tmp), sinks=recorder)
                return result.summary["wall_time_s"] / args.steps * 1e6

        return go

    results = [("raw mj_step", _time(raw, args.repeats, args.steps))]
    for backend in ("python", "compiled"):
        results.append((f"law [{backend}]", _time(law(backend, False), args.repeats, args.steps)))
    for backend in ("python", "compiled"):
        fn = law(backend, True)
        results.append((f"law + monitor [{backend}]", _time(fn, args.repeats, args.steps)))
    for name, sinks in (("runner, no sinks", False), ("full pipeline (MCAP+Rerun)", True)):
        for backend in ("python", "compiled"):
            fn = runner_loop(backend, sinks)
            walls = [fn() for _ in range(args.repeats)]
            results.append((f"{name} [{backend}]", statistics.median(walls)))
    base = results[0][1]
    print(
        f"{args.integrator}, 1 ms, {args.steps} steps, median of {args.repeats}, "
        f"mujoco {mujoco.__version__}"
    )
    print(f"{'':40s} {'us/step':>9s} {'x raw':>7s} {'raw/x':>7s}")
    for name, us in results:
        print(f"{name:40s} {us:9.1f} {us / base:7.2f} {base / us:7.2f}")


if __name__ == "__main__":
    main()
