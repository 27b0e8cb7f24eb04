"""What the compiled law adds to mj_step, paired back to back (medians of ratios).

    python benchmarks/bench_native.py [--steps 2000] [--rounds 15]

For each integrator: the plain model (motors, no callback, ctrl 0), the compiled law alone
(the law plugin driving the same actuators) and the compiled model as runs use it (the law
plus the monitor's sensor plugin, monitor/in_step.py) step 2000 steps alternately,
``--rounds`` times; each printed ratio is the median of the per-round ratios, which a drifting
machine load affects far less than separate medians. The issue's target for the law: <= 1.10
on both integrators.
Last, the cost of one law evaluation: paired mj_forward on the two models, the difference.
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import time

import mujoco

from dualarm_sim.build import initial_data, setup_run
from dualarm_sim.native.backend import compiled_scene
from dualarm_sim.scenario import load_scenario


def _loop(model: mujoco.MjModel, data: mujoco.MjData, steps: int, fn=mujoco.mj_step) -> float:
    t0 = time.perf_counter()
    for _ in range(steps):
        fn(model, data)
    return (time.perf_counter() - t0) / steps * 1e6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--rounds", type=int, default=15)
    args = parser.parse_args()
    print(f"pp_hold, 1 ms, {args.steps} steps x {args.rounds} rounds, mujoco {mujoco.__version__}")
    print(
        f"{'integrator':14s} {'raw us':>8s} {'law us':>8s} {'ratio':>7s}"
        f" {'law+sensor us':>14s} {'ratio':>7s}"
    )
    for integrator in ("RK4", "implicitfast"):
        setups = {
            b: setup_run(
                load_scenario(
                    "pp_hold", [f"model.integrator={integrator}", f"controller.backend={b}"]
                )
            )
            for b in ("python", "compiled")
        }
        py = setups["python"]
        law_scene = compiled_scene(
            py.scene, py.controller, py.controller.references.at(0.0), monitor_sensor=False
        )
        setups["law"] = dataclasses.replace(
            py, scene=law_scene, data=initial_data(py.scenario, law_scene)
        )
        times: dict[str, list[float]] = {b: [] for b in ("python", "law", "compiled")}
        for _ in range(args.rounds):
            for backend, out in times.items():
                s = setups[backend]
                out.append(_loop(s.scene.model, s.data, args.steps))
        raw = times["python"]
        law = statistics.median(c / r for r, c in zip(raw, times["law"], strict=True))
        full = statistics.median(c / r for r, c in zip(raw, times["compiled"], strict=True))
        print(
            f"{integrator:14s} {statistics.median(raw):8.1f} {statistics.median(times['law']):8.1f}"
            f" {law:7.3f} {statistics.median(times['compiled']):14.1f} {full:7.3f}"
        )
    # One law evaluation: mj_forward (one actuation stage) on the two models, paired.
    setups = {
        b: setup_run(load_scenario("pp_hold", [f"controller.backend={b}"]))
        for b in ("python", "compiled")
    }
    extra = []
    for _ in range(args.rounds):
        r, c = (
            _loop(setups[b].scene.model, setups[b].data, args.steps, mujoco.mj_forward)
            for b in ("python", "compiled")
        )
        extra.append(c - r)
    print(f"one compiled law evaluation (mj_forward, paired): {statistics.median(extra):.2f} us")


if __name__ == "__main__":
    main()
