"""Peak RSS of a run against its length: the monitor keeps bounded windows, so it is flat.

    python benchmarks/bench_memory.py [--durations 10 60 600] [--scenario pp_hold]

Each duration runs in a fresh process (runner.run with the MCAP sink on and Rerun off, the
monitor's default bounded window, as `dualarm run --rerun off` does before drawing
report.png); its peak RSS is the child's ru_maxrss (os.wait4). Also printed: the same for
``keep_series=True`` at the shortest duration (the whole history, ~1 kB per state), and the
ratio of each peak to the shortest run's. The issue's target: a 10-minute run within 1.25x of
a 10-s one.

    python benchmarks/bench_memory.py --report [--durations 10 600]

report.png instead, per duration: the run alone (as above); the run with the report sink on
(what `dualarm run` does: recording/report_data.py, fed the recorder's blocks) and its report
drawn from that sink (`write_report`); then in a fresh process the same report streamed from
the run's MCAP (`make_report`, what `dualarm report` does). Time and peak RSS of each, with the
ratio to the shortest run. With ``--whole-history`` also the old data path (the whole MCAP
decoded with `read_run`, then drawn) at the durations <= 60 s.
"""

from __future__ import annotations

import argparse
import json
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


REPORT_CHILD = """
import json, sys, time
from pathlib import Path
from dualarm_sim.recording.report import write_report
from dualarm_sim.recording.report_data import ReportData
from dualarm_sim.runner import run
from dualarm_sim.scenario import load_scenario
from dualarm_sim.sinks import make_recorder
scenario = load_scenario(sys.argv[1], [f"run.duration={sys.argv[2]}"])
out, data = Path(sys.argv[3]), ReportData(threaded=True)  # as dualarm run
t0 = time.perf_counter()
result = run(scenario, out_dir=out, sinks=lambda s, d: make_recorder(s, d, rerun="off",
             mcap=True, report=data))
t1 = time.perf_counter()
write_report(data, out / "report.png", summary=result.summary)
print(json.dumps({"run": t1 - t0, "report": time.perf_counter() - t1}))
"""
FILE_CHILD = """
import json, sys, time
from pathlib import Path
t0 = time.perf_counter()
from dualarm_sim.recording import report
from dualarm_sim.recording.mcap_read import read_run
from dualarm_sim.recording.report_data import ReportData
t1 = time.perf_counter()
if sys.argv[2] == "stream":
    report.make_report(sys.argv[1], sys.argv[1] + ".png")
else:  # the old data path: every row of every topic in memory
    data = ReportData.from_run(read_run(sys.argv[1]))
    report.write_report(data, sys.argv[1] + ".png", summary=report.load_summary(Path(sys.argv[1])))
print(json.dumps({"import": t1 - t0, "report": time.perf_counter() - t1}))
"""


def _child(code: str, *argv: str) -> tuple[float, dict[str, float]]:
    """(peak RSS [MB], the child's JSON output + "process": its wall time [s]) of `code` in a
    fresh process."""
    t0 = time.perf_counter()
    proc = subprocess.Popen([sys.executable, "-c", code, *argv], stdout=subprocess.PIPE, text=True)
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    out = proc.stdout.read().strip() if proc.stdout else ""
    if status != 0:
        raise SystemExit(f"child {argv} failed (status {status})")
    return usage.ru_maxrss / 1024.0, json.loads(out.splitlines()[-1]) | {"process": wall}


def report_costs(scenario: str, durations: list[float], whole_history: bool) -> None:
    """The report.png table (see the module docstring)."""
    rows = []
    for d in durations:
        alone_mb, alone_wall, _ = peak_rss_mb(scenario, d, False)
        with tempfile.TemporaryDirectory() as tmp:
            run_mb, live = _child(REPORT_CHILD, scenario, str(d), f"{tmp}/run")
            mcap = f"{tmp}/run/run.mcap"
            file_mb, stream = _child(FILE_CHILD, mcap, "stream")
            old = None
            if whole_history and d <= 60:
                old = _child(FILE_CHILD, mcap, "whole")
            size = os.path.getsize(mcap) / 1e6
        rows.append((d, run_mb, live, file_mb, stream, old, size, alone_mb, alone_wall))
    print(f"{scenario}: report.png, MCAP on, Rerun off, one fresh process each")
    print(
        f"{'run':>7s} {'MCAP MB':>8s} | {'no report: process s':>20s} {'peak MB':>8s} | "
        f"{'+ report sink: process s':>24s} {'report s':>9s} "
        f"{'peak MB':>8s} | {'from the MCAP: s':>16s} {'peak MB':>8s}"
        + (f" | {'read_run path: s':>16s} {'peak MB':>8s}" if whole_history else "")
    )
    for d, run_mb, live, file_mb, stream, old, size, alone_mb, alone_wall in rows:
        line = (
            f"{d:6g}s {size:8.1f} | {alone_wall:20.2f} {alone_mb:8.1f} | "
            f"{live['process']:24.2f} {live['report']:9.3f} {run_mb:8.1f} | "
            f"{stream['report']:16.2f} {file_mb:8.1f}"
        )
        if whole_history:
            line += f" | {old[1]['report']:16.2f} {old[0]:8.1f}" if old else " |   (not run)"
        print(line)
    base = rows[0]
    for d, run_mb, live, file_mb, stream, *_ in rows[1:]:
        ratio = live["report"] / base[2]["report"]
        print(
            f"{d:g} s vs {base[0]:g} s: report from the sink {ratio:.2f}x "
            f"time, run+report peak {run_mb / base[1]:.2f}x; from the MCAP "
            f"{stream['report'] / base[4]['report']:.2f}x time, peak {file_mb / base[3]:.2f}x"
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--durations", type=float, nargs="+", default=[10.0, 60.0, 600.0])
    parser.add_argument("--scenario", default="pp_hold")
    parser.add_argument("--report", action="store_true", help="the report.png table instead")
    parser.add_argument("--whole-history", action="store_true", help="with --report: old path")
    args = parser.parse_args()
    durations = sorted(args.durations)
    if args.report:
        report_costs(args.scenario, durations, args.whole_history)
        return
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
