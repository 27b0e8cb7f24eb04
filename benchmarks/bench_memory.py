"""Peak RSS of a run against its length: the monitor keeps bounded windows, so it is flat.

    python benchmarks/bench_memory.py [--durations 10 60 600] [--scenario pp_hold]

Each duration runs in a fresh process (runner.run with the MCAP sink on and Rerun off, the
monitor's default bounded window, as `dualarm run --rerun off` does before drawing
report.png); its peak RSS is the child's ru_maxrss (os.wait4). Also printed: the same for
``keep_series=True`` at the shortest duration (the whole history, ~1 kB per state), and the
ratio of each peak to the shortest run's. The issue's target: a 10-minute run within 1.25x of
a 10-s one. report.png is not part of this: it reads the whole MCAP (recording/report.py).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time

CHILD = """
import sys
from pathlib import Path
from dualarm_sim.runner import run
from dualarm_sim.scenario import load_scenario
from dualarm_sim.sinks import make_recorder
scenario = load_scenario(sys.argv[1], [f"run.duration={sys.argv[2]}"])
result = run(scenario, out_dir=Path(sys.argv[3]), keep_series=sys.argv[4] == "1",
             sinks=lambda setup, d: make_recorder(setup, d, rerun="off", mcap=True))
print(result.summary["steps"], result.summary["verdict"])
"""


def peak_rss_mb(scenario: str, duration: float, keep_series: bool) -> tuple[float, float, str]:
    """(peak RSS [MB], wall [s], child's output) of one run in a fresh process."""
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        proc = subprocess.Popen(
            [sys.executable, "-c", CHILD, scenario, str(duration), f"{tmp}/run",
             "1" if keep_series else "0"],
            stdout=subprocess.PIPE, text=True,
        )  # fmt: skip
        _, status, usage = os.wait4(proc.pid, 0)
        wall = time.perf_counter() - t0
        out = proc.stdout.read().strip() if proc.stdout else ""
        if status != 0:
            raise SystemExit(f"run of {duration} s failed (status {status})")
    return usage.ru_maxrss / 1024.0, wall, out  # ru_maxrss is in kB on Linux


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--durations", type=float, nargs="+", default=[10.0, 60.0, 600.0])
    parser.add_argument("--scenario", default="pp_hold")
    args = parser.parse_args()
    durations = sorted(args.durations)
    rows = [(f"{d:g} s", *peak_rss_mb(args.scenario, d, False)) for d in durations]
    rows.append(
        (f"{durations[0]:g} s keep_series", *peak_rss_mb(args.scenario, durations[0], True))
    )
    base = rows[0][1]
    print(f"{args.scenario}, MCAP on, Rerun off, one fresh process per run")
    print(f"{'run':24s} {'peak RSS MB':>12s} {'x shortest':>11s} {'wall s':>8s}  result")
    for name, mb, wall, out in rows:
        print(f"{name:24s} {mb:12.1f} {mb / base:11.3f} {wall:8.1f}  {out}")


if __name__ == "__main__":
    main()
