"""Per-step cost of the pipeline, side by side in one run (medians of repeats, us/step).

    python benchmarks/bench_pipeline.py [--steps 2000] [--repeats 5] [--integrator RK4]

Rows, all on the same model (pp_hold's scene):
  raw mj_step          no callback, ctrl 0
  controller only      PP law as the control callback (continuous mode)
  controller+monitor   + the energy monitor's evaluation of every post-step state
  full pipeline        runner.run with MCAP + Rerun (save) sinks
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
    scenario = load_scenario(
        "pp_hold", [f"run.duration={duration}", f"model.integrator={args.integrator}"]
    )

    def raw() -> None:
        setup = setup_run(scenario)
        for _ in range(args.steps):
            mujoco.mj_step(setup.scene.model, setup.data)

    def controller_only() -> None:
        setup = setup_run(scenario)
        with control_callback(setup.controller):
            for _ in range(args.steps):
                mujoco.mj_step(setup.scene.model, setup.data)

    def controller_monitor() -> None:
        setup = setup_run(scenario)
        form = LyapunovForm("pp", setup.controller.gains, 1e4, 50.0, setup.home.p_G)
        monitor = EnergyMonitor(
            setup.scene, setup.controller, setup.controller.references, form,
            n_steps=args.steps, sampled=False,
        )  # fmt: skip
        with control_callback(setup.controller):
            monitor.observe(setup.data, 0)
            for k in range(args.steps):
                mujoco.mj_step(setup.scene.model, setup.data)
                monitor.observe(setup.data, k + 1)
                monitor.ready()

    def full(sinks: bool):
        def go() -> None:
            with tempfile.TemporaryDirectory() as tmp:
                recorder = (lambda s, d: make_recorder(s, d, rerun="save")) if sinks else None
                result = run(scenario, out_dir=Path(tmp), sinks=recorder)
                go.wall = result.summary["wall_time_s"]  # type: ignore[attr-defined]

        return go

    rows = [
        ("raw mj_step", raw),
        ("controller only", controller_only),
        ("controller + monitor", controller_monitor),
    ]
    results = [(name, _time(fn, args.repeats, args.steps)) for name, fn in rows]
    for name, sinks in (("runner, no sinks", False), ("full pipeline (MCAP+Rerun)", True)):
        fn = full(sinks)
        walls = []
        for _ in range(args.repeats):
            fn()
            walls.append(fn.wall / args.steps * 1e6)
        results.append((name + " [loop only]", statistics.median(walls)))
    base = results[0][1]
    print(
        f"{args.integrator}, 1 ms, {args.steps} steps, median of {args.repeats}, "
        f"mujoco {mujoco.__version__}"
    )
    print(f"{'':32s} {'us/step':>9s} {'x raw':>7s} {'+us vs prev':>12s}")
    prev = None
    for name, us in results:
        delta = "" if prev is None else f"{us - prev:+.1f}"
        print(f"{name:32s} {us:9.1f} {us / base:7.1f} {delta:>12s}")
        prev = us


if __name__ == "__main__":
    main()
