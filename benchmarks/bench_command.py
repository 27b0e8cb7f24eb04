"""A whole `dualarm run` command against raw mj_step of the same run, side by side in one run.

    python benchmarks/bench_command.py [--duration 10] [--repeats 3] [--integrator RK4 implicitfast]

Per integrator, interleaved rounds of:
  raw mj_step        pp_hold's model (python backend: plain motors, ctrl 0) stepped
                     duration / timestep times from its initial state, in this process
  import floor       `python -c "import mujoco, numpy"`: what any Python command pays first
  dualarm run        `dualarm run pp_hold --set run.duration=D --rerun save --quiet` as a
                     fresh process (MCAP + Rerun + report.png: everything a user waits for)
  its step loop      that run's summary.json wall_time_s (runner.run's stepping loop)
  runner.run         the same run in this process, runner.run from call to return with the
                     MCAP and Rerun sinks (build, sink open, the loop, the sinks' drain and
                     close, the verdict; not the imports and not report.png)
Printed: medians [s] and raw/x, the fraction of raw speed (the issue's ">= 0.5x" reads as
raw time / command time). The machines are shared and noisy: read the ratios.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import mujoco

from dualarm_sim.build import setup_run
from dualarm_sim.scenario import load_scenario


def raw_seconds(duration: float, integrator: str) -> float:
    setup = setup_run(
        load_scenario(
            "pp_hold",
            [
                f"run.duration={duration}",
                f"model.integrator={integrator}",
                "controller.backend=python",
            ],
        )
    )
    m, d = setup.scene.model, setup.data
    t0 = time.perf_counter()
    for _ in range(setup.n_steps):
        mujoco.mj_step(m, d)
    return time.perf_counter() - t0


def in_process(duration: float, integrator: str, out: Path) -> float:
    """runner.run from call to return with MCAP + Rerun (save) [s]."""
    from dualarm_sim.runner import run
    from dualarm_sim.sinks import make_recorder

    scenario = load_scenario(
        "pp_hold", [f"run.duration={duration}", f"model.integrator={integrator}"]
    )
    t0 = time.perf_counter()
    run(scenario, out_dir=out, sinks=lambda s, d: make_recorder(s, d, rerun="save", mcap=True))
    return time.perf_counter() - t0


def import_floor() -> float:
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", "import mujoco, numpy"], check=True)
    return time.perf_counter() - t0


def command(duration: float, integrator: str, out: Path) -> tuple[float, float]:
    """Wall time of the whole command [s] and its step loop's (summary wall_time_s)."""
    argv = [
        sys.executable, "-m", "dualarm_sim.cli", "run", "pp_hold",
        "--set", f"run.duration={duration}", "--set", f"model.integrator={integrator}",
        "--rerun", "save", "--quiet", "--out", str(out),
    ]  # fmt: skip
    t0 = time.perf_counter()
    subprocess.run(argv, check=True, stdout=subprocess.DEVNULL)
    wall = time.perf_counter() - t0
    return wall, float(json.loads((out / "summary.json").read_text())["wall_time_s"])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=10.0)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--integrator", nargs="+", default=["RK4", "implicitfast"])
    args = parser.parse_args()
    print(f"pp_hold, {args.duration} s at 1 ms, median of {args.repeats} rounds, "
          f"mujoco {mujoco.__version__}")  # fmt: skip
    print(f"{'':14s} {'raw':>7s} {'floor':>7s} {'command':>8s} {'loop':>7s} {'run()':>7s} "
          f"{'raw/command':>12s} {'raw/loop':>9s} {'raw/run()':>10s}")  # fmt: skip
    with tempfile.TemporaryDirectory() as tmp:
        for integrator in args.integrator:
            rows: dict[str, list[float]] = {
                k: [] for k in ("raw", "floor", "command", "loop", "run")
            }
            for r in range(args.repeats):
                rows["raw"].append(raw_seconds(args.duration, integrator))
                rows["floor"].append(import_floor())
                wall, loop = command(args.duration, integrator, Path(tmp) / f"{integrator}{r}")
                rows["command"].append(wall)
                rows["loop"].append(loop)
                rows["run"].append(
                    in_process(args.duration, integrator, Path(tmp) / f"i{integrator}{r}")
                )
            med = {k: statistics.median(v) for k, v in rows.items()}
            ratio = {
                k: statistics.median(a / b for a, b in zip(rows["raw"], rows[k], strict=True))
                for k in ("command", "loop", "run")
            }
            print(
                f"{integrator:14s} {med['raw']:7.3f} {med['floor']:7.3f} {med['command']:8.3f} "
                f"{med['loop']:7.3f} {med['run']:7.3f} {ratio['command']:12.2f} "
                f"{ratio['loop']:9.2f} {ratio['run']:10.2f}"
            )


if __name__ == "__main__":
    main()
