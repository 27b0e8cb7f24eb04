"""Cost of moving references and real joints, side by side in one run (medians, us/step).

    python benchmarks/bench_moving.py [--steps 1500] [--repeats 3]

Rows: runner.run without sinks, same steps, RK4 at 1 ms:
  pp_squeeze              targets at rest (the baseline)
  pp_squeeze + path       the same with a load path (law evaluates the path at each RK4
                          stage; the monitor computes P_ref)
  ... + path, python      the same on controller.backend = "python" (the rows above run on
                          "auto": compiled where the library loads)
  pp_squeeze + friction   0.5 N m joint friction (the monitor's constraint stage every step)
  pp_hetero_squeeze       a UR10e leader, UR5e follower (arm class only: same cost expected)
The machines are shared and noisy: read the ratios, not the absolute numbers.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

from dualarm_sim.runner import run
from dualarm_sim.scenario import load_scenario

PATH = (
    "targets.path=[{t = 0.3, offset = [0, 0, 0]}, {t = 1.2, offset = [0, 0.1, 0.1], angle = -0.2}]"
)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=1500)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    duration = f"run.duration={args.steps * 1e-3}"
    cases = {
        "pp_squeeze": ("pp_squeeze", []),
        "pp_squeeze + path": ("pp_squeeze", [PATH]),
        "pp_squeeze + path, python": ("pp_squeeze", [PATH, "controller.backend=python"]),
        "pp_squeeze + friction": ("pp_squeeze", ["model.joint_frictionloss=0.5"]),
        "pp_hetero_squeeze": ("pp_hetero_squeeze", []),
    }
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        for label, (name, overrides) in cases.items():
            scenario = load_scenario(name, [duration, *overrides])
            samples = []
            for r in range(args.repeats):
                t0 = time.perf_counter()
                run(scenario, out_dir=Path(tmp) / f"{len(results)}-{r}")
                samples.append((time.perf_counter() - t0) / args.steps * 1e6)
            results[label] = statistics.median(samples)
    base = results["pp_squeeze"]
    print(f"{'case':26s} {'us/step':>9s} {'ratio':>7s}")
    for label, us in results.items():
        print(f"{label:26s} {us:9.1f} {us / base:7.2f}")


if __name__ == "__main__":
    main()
