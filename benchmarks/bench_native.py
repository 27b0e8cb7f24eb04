"""What the compiled law adds to mj_step, paired back to back (medians of ratios).

    python benchmarks/bench_native.py [--steps 2000] [--rounds 15]

For each integrator: the plain model (motors, no callback, ctrl 0) and the compiled model
(the law plugin driving the same actuators) step 2000 steps alternately, ``--rounds`` times;
the printed ratio is the median of the per-round ratios, which a drifting machine load
affects far less than separate medians. The issue's target: <= 1.10 on both integrators.
Last, the cost of one law evaluation: paired mj_forward on the two models, the difference.
"""

from __future__ import annotations

import argparse
import statistics
import time

import mujoco

from dualarm_sim.build import setup_run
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
    print(f"{'integrator':14s} {'raw us':>8s} {'compiled us':>12s} {'ratio':>7s}")
    for integrator in ("RK4", "implicitfast"):
        setups = {
            b: setup_run(
                load_scenario(
                    "pp_hold", [f"model.integrator={integrator}", f"controller.backend={b}"]
                )
            )
            for b in ("python", "compiled")
        }
        raw: list[float] = []
        compiled: list[float] = []
        for _ in range(args.rounds):
            for backend, out in (("python", raw), ("compiled", compiled)):
                s = setups[backend]
                out.append(_loop(s.scene.model, s.data, args.steps))
        ratio = statistics.median(c / r for r, c in zip(raw, compiled, strict=True))
        print(
            f"{integrator:14s} {statistics.median(raw):8.1f} {statistics.median(compiled):12.1f}"
            f" {ratio:7.3f}"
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
