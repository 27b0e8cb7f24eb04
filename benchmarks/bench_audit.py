"""Audit accuracy: the power-balance residual against the timestep, per integrator.

    python benchmarks/bench_audit.py [--scenario pp_hold] [--duration 2]

Prints audit_residual_rel_rms for RK4, implicitfast and Euler at three timesteps and the
observed order log2(r(dt) / r(dt/2)). RK4 should show ~4 and stay below 1e-5 at 1 ms with
ks = 1e4; Euler and implicitfast ~1 (first order).
"""

from __future__ import annotations

import argparse
import math
import tempfile

import mujoco

from dualarm_sim.runner import run
from dualarm_sim.scenario import load_scenario

TIMESTEPS = (1e-3, 5e-4, 2.5e-4)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="pp_hold")
    parser.add_argument("--duration", type=float, default=2.0)
    args = parser.parse_args()
    print(f"{args.scenario}, {args.duration} s, mujoco {mujoco.__version__}")
    columns = f"{'integrator':12s} {'dt [s]':>8s} {'rel rms':>10s} {'rel max':>10s}"
    print(f"{columns} {'order':>6s} verdict")
    for integrator in ("RK4", "implicitfast", "Euler"):
        previous = None
        for dt in TIMESTEPS:
            scenario = load_scenario(
                args.scenario,
                [f"model.integrator={integrator}", f"model.timestep={dt}",
                 f"run.duration={args.duration}"],
            )  # fmt: skip
            with tempfile.TemporaryDirectory() as tmp:
                s = run(scenario, out_dir=tmp).summary
            rms = s["audit_residual_rel_rms"]
            order = "" if previous is None else f"{math.log2(previous / rms):.2f}"
            print(
                f"{integrator:12s} {dt:8.2e} {rms:10.3e} {s['audit_residual_rel_max']:10.3e} "
                f"{order:>6s} {s['verdict']}"
            )
            previous = rms


if __name__ == "__main__":
    main()
