"""Sweep throughput: single-run time, per-point overheads, and a parallel sweep against
the ideal ``single-run time x points / workers``.

    python benchmarks/bench_sweep.py [--points 200] [--duration 5] [--workers 2]
                                     [--scenario pp_hold] [--scheduler ADDRESS]

Measured in this process first (medians of ``--repeats``, after a warm-up run):
  worker start        spawn a Python process, import the package, `worker_init` (once per
                      worker, not per point: workers are reused for the whole sweep)
  model compile       build_scene for the scenario (per point: the model depends on it)
  setup_run           compile + home IK + controller + initial data (per point)
  single run          runner.run, no sinks (what `dualarm run` does minus recording);
                      "stepping" is its physics loop, the rest is setup + the verdict
  linearize           dualarm_sim.linearize.linearize (per point, if installed)
  run_point           one sweep point in this process: run + linearize + bookkeeping
Then a sweep of ``--points`` seeded random points over controller.kp and controller.kv (a
stable region, so every run lasts the full duration), on ``--workers`` local processes (or
a Dask scheduler). Target: sweep time <= 2 x single run x points / workers.
The machines are shared and noisy: the load average is printed with the numbers.

    python benchmarks/bench_sweep.py --breakdown --points 4 --duration 10 [--threads 1]

prints the CPU time of each stage of rollout groups in this process (batch stepping, the
monitor feed, set-up, linearisation, verdict), per step and point, against raw mj_step.

    python benchmarks/bench_sweep.py --whole-command [--points 64] [--duration 10]
                                     [--repeats 3] [--skip-runner]

instead times the whole ``dualarm sweep`` command (start-up, per-point build, batch or
runner stepping, linearisation, table and maps) on a 8 x 8 kp x kv grid (or --points
random ones), for each configuration below, ``--repeats`` times interleaved (each round
measures raw mj_step again), and prints the medians side by side: against ``cores x raw
mj_step`` throughput on pp_hold's model (the issue's target: >= 0.5): points x steps / sweep
time over cores x (1 / raw mj_step time); against the raw throughput of ``cores`` raw
processes stepping at once (on a shared machine, what the cores actually give MuJoCo now);
and the CPU ratio, points x steps x raw mj_step CPU time over the CPU seconds the command's
process tree used (what the ratio would be with the cores to itself).
"""

from __future__ import annotations

import argparse
import csv
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

from dualarm_sim.build import scene_params, setup_run
from dualarm_sim.runner import run
from dualarm_sim.scenario import load_scenario
from dualarm_sim.scene import build_scene
from dualarm_sim.sweep import SweepSpec, plan_sweep, run_point, run_sweep
from dualarm_sim.sweep.execute import linearize_available, local_cores

GRID = ("controller.kp=800:1200:lin2", "controller.kv=80:120:lin2")


def median_time(fn: Callable[[], object], repeats: int) -> float:
    samples = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        samples.append(time.perf_counter() - t0)
    return statistics.median(samples)


def worker_start(repeats: int) -> tuple[float, float]:
    """(bare interpreter start, start + import + worker_init) [s], medians."""
    code = "import dualarm_sim.sweep.execute as e; e.worker_init()"
    bare = median_time(lambda: subprocess.run([sys.executable, "-c", "pass"], check=True), repeats)
    full = median_time(lambda: subprocess.run([sys.executable, "-c", code], check=True), repeats)
    return bare, full


def raw_step_s(scenario_name: str, duration: float, steps: int = 3000) -> tuple[float, float]:
    """Median (wall, CPU) seconds per raw mj_step (no law, ctrl 0) on the scenario's
    python-backend model, in this process."""
    sc = load_scenario(scenario_name, [f"run.duration={duration}", "controller.backend=python"])
    import mujoco

    setup = setup_run(sc)
    walls, cpus = [], []
    for _ in range(5):
        t0, c0 = time.perf_counter(), time.process_time()
        for _ in range(steps):
            mujoco.mj_step(setup.scene.model, setup.data)
        walls.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
    return statistics.median(walls) / steps, statistics.median(cpus) / steps


RAW_CODE = """
import sys, time, mujoco
from dualarm_sim.build import setup_run
from dualarm_sim.scenario import load_scenario
s = setup_run(load_scenario(sys.argv[1], ["controller.backend=python"]))
n = int(sys.argv[2])
t0 = time.perf_counter()
for _ in range(n):
    mujoco.mj_step(s.scene.model, s.data)
print(time.perf_counter() - t0)
"""


def raw_concurrent_rate(scenario_name: str, processes: int, steps: int = 20000) -> float:
    """Total raw mj_step throughput [steps/s] of ``processes`` processes stepping at once
    (what the cores give raw MuJoCo under the machine's current load)."""
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", RAW_CODE, scenario_name, str(steps)], stdout=subprocess.PIPE
        )
        for _ in range(processes)
    ]
    times = [float(p.communicate()[0]) for p in procs]
    return sum(steps / t for t in times)


def _children_cpu() -> float:
    """CPU seconds (user + system) of the waited-for child processes so far (a sweep's own
    pool workers are its children, waited for by it, so they are counted too)."""
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def whole_command(args: argparse.Namespace) -> None:
    cores = local_cores()
    sets = ["--set", f"run.duration={args.duration}", "--set", "controller.backend=compiled"]
    if args.points == 64:
        grid = ["--grid", "controller.kp=600:1400:lin8", "--grid", "controller.kv=60:140:lin8"]
    else:
        grid = ["--grid", GRID[0], "--grid", GRID[1], "--samples", str(args.points)]
    steps = round(args.duration / load_scenario(args.scenario).model.timestep)
    configs = {
        f"rollout, {cores} workers x 1 thread": ["--workers", str(cores), "--rollout-threads", "1"],
        f"rollout, 1 worker x {cores} threads": ["--workers", "1", "--rollout-threads", str(cores)],
        f"runner.run per point, {cores} workers": ["--rollout-threads", "0"],
    }
    if args.skip_runner:
        configs = {k: v for k, v in configs.items() if "runner" not in k}
    print(
        f"dualarm sweep {args.scenario}: {args.points} points x {args.duration:g} s "
        f"({steps} steps each); {cores} cores; {args.repeats} runs of each, interleaved; "
        f"load average {os.getloadavg()[0]:.2f}"
    )
    work = args.points * steps
    results: dict[str, list[tuple[float, float, float, float]]] = {k: [] for k in configs}
    raws = []
    for r in range(args.repeats):
        raw, raw_cpu = raw_step_s(args.scenario, args.duration)
        concurrent = raw_concurrent_rate(args.scenario, cores)
        raws.append((raw, concurrent))
        for name, extra in configs.items():
            with tempfile.TemporaryDirectory() as tmp:
                cmd = [sys.executable, "-m", "dualarm_sim.cli", "sweep", args.scenario, *grid,
                       *sets, *extra, "--out", str(Path(tmp) / "sweep"), "--quiet"]  # fmt: skip
                c0, t0 = _children_cpu(), time.perf_counter()
                subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
                wall, cpu = time.perf_counter() - t0, _children_cpu() - c0
            rate = work / wall
            results[name].append(
                (wall, rate / (cores / raw), rate / concurrent, work * raw_cpu / cpu)
            )
        print(
            f"  run {r + 1}: raw {raw * 1e6:.1f} us/step, {cores} processes at once "
            f"{concurrent:.0f} steps/s; "
            + "; ".join(f"{n}: {v[-1][1]:.2f}" for n, v in results.items())
            + f" (load average {os.getloadavg()[0]:.2f})"
        )
    raw_med = statistics.median(r for r, _ in raws)
    print(
        f"medians of {args.repeats}: raw mj_step {raw_med * 1e6:.1f} us/step ({cores} x raw = "
        f"{cores / raw_med:.0f} steps/s), {cores} raw processes at once "
        f"{statistics.median(c for _, c in raws):.0f} steps/s"
    )
    print(
        f"{'configuration':42s} {'wall':>8s}  {'points/s':>8s}  "
        f"{'ratio to ' + str(cores) + ' x raw':>16s}  {'to concurrent raw':>17s}  {'CPU ratio':>9s}"
    )
    for name, runs in results.items():
        wall, ratio, conc, cpu = (statistics.median(x[i] for x in runs) for i in range(4))
        print(
            f"{name:42s} {wall:7.2f}s  {args.points / wall:8.2f}  {ratio:16.2f}  {conc:17.2f}"
            f"  {cpu:9.2f}"
        )
    print(
        "ratio: points x steps / wall time over cores x raw mj_step rate (the issue's target, "
        ">= 0.5); to concurrent raw: over what cores raw processes stepping at once got in "
        "the same run; CPU ratio: points x steps x raw mj_step CPU time over the CPU time "
        "the whole command used (its ratio with the cores to itself, start-up excepted)"
    )
    print(f"load average after {os.getloadavg()[0]:.2f}")


def breakdown(args: argparse.Namespace) -> None:
    """CPU time of each stage of a rollout group (sweep/execute.py `_run_group`) in this
    process, per physics step and point, against raw mj_step's CPU time per step."""
    import mujoco.batch

    import dualarm_sim.build as build_module
    import dualarm_sim.sweep.execute as execute
    import dualarm_sim.sweep.rollout as rollout_module

    execute.worker_init()
    spent: dict[str, float] = {}

    def timed(owner: object, name: str, label: str) -> None:
        real = getattr(owner, name)

        def wrapper(*a: object, **k: object) -> object:
            t0 = time.thread_time()  # the calling thread's CPU (the batch steps on its own)
            try:
                return real(*a, **k)
            finally:
                spent[label] = spent.get(label, 0.0) + time.thread_time() - t0

        setattr(owner, name, wrapper)

    timed(mujoco.batch.Batch, "rollout", "batch stepping (law + monitor sensor in C)")
    timed(rollout_module._Point, "take", "monitor feed (observe_rows, statistics)")
    timed(rollout_module._Point, "finish", "final row, verdict, summary")
    timed(rollout_module._Point, "__init__", "monitor and statistics set-up")
    timed(build_module, "setup_run", "setup_run (build, home IK, controller)")
    timed(execute, "_add_linearization", "linearisation")
    scenarios = [
        load_scenario(
            args.scenario,
            [
                f"run.duration={args.duration}",
                "controller.backend=compiled",
                f"controller.kp={800 + 10 * i}",
            ],
        )
        for i in range(args.points)
    ]
    _, raw_cpu = raw_step_s(args.scenario, args.duration)
    c0 = time.process_time()
    size = 2 * args.threads
    for i in range(0, len(scenarios), size):
        execute._run_group(scenarios[i : i + size], args.threads)
    cpu = time.process_time() - c0
    work = args.points * round(args.duration / scenarios[0].model.timestep)
    print(
        f"{args.points} points x {args.duration:g} s of {args.scenario} in groups of {size} on "
        f"{args.threads} thread(s); raw mj_step {raw_cpu * 1e6:.1f} us CPU/step; load average "
        f"{os.getloadavg()[0]:.2f}"
    )
    for label, t in sorted(spent.items(), key=lambda kv: -kv[1]):
        print(
            f"  {label:44s} {t / work * 1e6:6.2f} us/step/point  ({t / work / raw_cpu:.2f} x raw)"
        )
    print(f"  {'all (process CPU)':44s} {cpu / work * 1e6:6.2f} us/step/point  "
          f"({cpu / work / raw_cpu:.2f} x raw: CPU ratio {work * raw_cpu / cpu:.2f})")  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--whole-command", action="store_true")
    parser.add_argument("--breakdown", action="store_true", help="CPU per stage of a group")
    parser.add_argument("--threads", type=int, default=1, help="--breakdown: batch threads")
    parser.add_argument("--skip-runner", action="store_true", help="--whole-command: rollout only")
    parser.add_argument("--points", type=int, default=200)
    parser.add_argument("--duration", type=float, default=5.0, help="run.duration [s]")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--scenario", default="pp_hold")
    parser.add_argument("--scheduler", help="Dask scheduler address (default: local pool)")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    if args.whole_command:
        whole_command(args)
        return
    if args.breakdown:
        breakdown(args)
        return
    sets = (f"run.duration={args.duration}",)
    scenario = load_scenario(args.scenario, sets)
    steps = round(args.duration / scenario.model.timestep)
    print(
        f"scenario {args.scenario}, {args.duration:g} s = {steps} steps at "
        f"{1 / scenario.model.timestep:g} Hz; {local_cores()} usable cores; "
        f"load average {os.getloadavg()[0]:.2f}"
    )

    with tempfile.TemporaryDirectory() as tmp:
        counter = iter(range(10**6))

        def one_run() -> dict:
            return run(scenario, out_dir=Path(tmp) / f"run{next(counter)}").summary

        one_run()  # warm-up: imports, caches
        bare, started = worker_start(args.repeats)
        compile_s = median_time(lambda: build_scene(scene_params(scenario)), args.repeats * 3)
        setup_s = median_time(lambda: setup_run(scenario), args.repeats * 3)
        runs = [(time.perf_counter(), one_run(), time.perf_counter()) for _ in range(args.repeats)]
        single = statistics.median(t1 - t0 for t0, _, t1 in runs)
        stepping = statistics.median(s["wall_time_s"] for _, s, _ in runs)
        if linearize_available():
            from dualarm_sim.linearize import linearize

            lin_s: float | None = median_time(lambda: linearize(scenario), args.repeats)
        else:
            lin_s = None
        point = median_time(lambda: run_point(scenario), args.repeats)

    print(
        f"worker start         {started:8.3f} s  (bare interpreter {bare:.3f} s; once per worker)"
    )
    print(f"model compile        {compile_s * 1e3:8.1f} ms (per point)")
    print(f"setup_run            {setup_s * 1e3:8.1f} ms (per point, includes the compile)")
    print(
        f"single run           {single:8.3f} s  (stepping {stepping:.3f} s = "
        f"{stepping / steps * 1e6:.0f} us/step; setup + verdict {single - stepping:.3f} s)"
    )
    print(
        "linearize            "
        + (f"{lin_s:8.3f} s  (per point)" if lin_s is not None else "     n/a (not installed)")
    )
    print(f"run_point            {point:8.3f} s  (one sweep point in this process)")

    workers = args.workers
    plan = plan_sweep(SweepSpec(args.scenario, grids=GRID, sets=sets, samples=args.points, seed=0))
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        result = run_sweep(plan, Path(tmp), workers=workers, scheduler=args.scheduler)
        sweep_s = time.perf_counter() - t0
        with open(result.table, newline="") as f:
            rows = list(csv.DictReader(f))
    assert result.complete, "the sweep did not finish"
    statuses = {r["status"] for r in rows}
    mean_point = statistics.fmean(float(r["wall_time_s"]) for r in rows)
    ideal = single * args.points / workers
    ideal_point = point * args.points / workers
    backend = f"Dask {args.scheduler}" if args.scheduler else f"{workers} local processes"
    print(
        f"sweep                {sweep_s:8.2f} s  ({args.points} points on {backend}; "
        f"statuses {sorted(statuses)}; verdicts {result.counts})"
    )
    print(
        f"  point in a worker  {mean_point:8.3f} s  mean wall_time_s "
        f"(vs {point:.3f} s alone: x{mean_point / point:.2f} from sharing the cores)"
    )
    print(
        f"  per-point overhead {(sweep_s * workers / args.points - mean_point) * 1e3:8.1f} ms "
        "(sweep time x workers / points - mean point time: scheduling, start, table)"
    )
    print(f"ideal = single run x points / workers = {ideal:.2f} s")
    print(
        f"ratio sweep / ideal  {sweep_s / ideal:8.2f}  (target <= 2); against run_point "
        f"(run + linearize) x points / workers = {ideal_point:.2f} s: {sweep_s / ideal_point:.2f}"
    )
    print(f"load average after   {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
