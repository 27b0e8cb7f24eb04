"""``dualarm sweep``: run a scenario over a parameter grid and draw its stability maps.

    dualarm sweep SCENARIO --grid KEY=LO:HI:logN|KEY=LO:HI:linN|KEY=V1,V2,... [--grid ...]
                  [--set key.path=value ...] [--samples N [--seed S]] [--out DIR]
                  [--workers N] [--rollout-threads T] [--scheduler ADDRESS|local] [--max-points K]
                  [--map X,Y ...] [--map-reduce worst|first] [--no-maps] [--quiet]

Exit status: 0 when the points asked for ran (``--max-points`` may leave some for later),
1 when any point in the table failed to run (verdict "error": the build refused it, or the
run raised; each is printed with its reason), 2 for bad input before anything runs (one
line naming the grid key or option), 130 for Ctrl-C (the table keeps every finished point:
rerun with the same arguments and ``--out DIR`` to resume).
"""

from __future__ import annotations

import argparse
import shlex
import time
from typing import Any

from dualarm_sim.scenario import ScenarioError

EXIT_OK, EXIT_FAILED_POINTS, EXIT_INTERRUPTED = 0, 1, 130
MAX_SHOWN_FAILURES = 20  # failed points printed one per line; the rest are counted


def parse_map(text: str, keys: list[str]) -> tuple[str, str | None]:
    """``X,Y`` (or ``X`` for a strip) -> the two swept keys; ScenarioError if not swept."""
    parts = [p.strip() for p in text.split(",")]
    if not 1 <= len(parts) <= 2 or not all(parts) or len(set(parts)) != len(parts):
        raise ScenarioError("--map", f"--map {text}: expected X,Y (two different swept keys)")
    for key in parts:
        if key not in keys:
            raise ScenarioError(
                "--map", f"--map {text}: {key} is not a swept key (swept: {', '.join(keys)})"
            )
    return parts[0], parts[1] if len(parts) == 2 else None


def _resume_hint(args: argparse.Namespace, sweep_dir: Any) -> str:
    """The command that resumes this sweep (the arguments that define it, and --out)."""
    argv = ["dualarm", "sweep", args.scenario]
    argv += [x for g in args.grid for x in ("--grid", g)]
    argv += [x for s in args.set for x in ("--set", s)]
    if args.samples is not None:
        argv += ["--samples", str(args.samples), "--seed", str(args.seed or 0)]
    argv += ["--out", str(sweep_dir)]
    return " ".join(shlex.quote(a) for a in argv)


def _failed_points(sweep_dir: Any, keys: list[str]) -> list[str]:
    """One line per table row whose point could not run: its id, values, status, reason."""
    from dualarm_sim.sweep.execute import ERROR, read_table

    _, rows = read_table(sweep_dir)
    return [
        f"point {r['point_id']} ({', '.join(k + '=' + r.get(k, '') for k in keys)}): "
        f"{r.get('status', '')}: {r.get('error', '') or 'no reason recorded'}"
        for r in rows
        if r.get("verdict") == ERROR
    ]


def _rows_without_rho(sweep_dir: Any) -> int:
    """Rows that ran but lack a spectral radius while the linearizer is installed."""
    from dualarm_sim.sweep.execute import linearize_available, read_table

    if not linearize_available():
        return 0
    _, rows = read_table(sweep_dir)
    return sum(
        1
        for r in rows
        if r["status"] in ("completed", "diverged") and not r["spectral_radius"] and not r["error"]
    )


def cmd_sweep(args: argparse.Namespace) -> int:
    """Plan (validating every point), run the missing points, draw the maps."""
    from pathlib import Path

    from rich.console import Console
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    from dualarm_sim.sweep.execute import SweepSpec, local_cores, plan_sweep, run_sweep
    from dualarm_sim.sweep.maps import REDUCTIONS, default_pairs, make_maps
    from dualarm_sim.sweep.throughput import Throughput, raw_step_rate

    t_start = time.perf_counter()

    def wall_s() -> float:
        """The command's wall time so far [s] (planning and the raw measurement included)."""
        return time.perf_counter() - t_start

    if args.samples is None and args.seed is not None:
        raise ScenarioError("--seed", "--seed: only with --samples N")
    if args.workers is not None and args.workers < 0:
        raise ScenarioError("--workers", f"--workers: must be >= 0, got {args.workers}")
    if args.rollout_threads is not None and args.rollout_threads < 0:
        why = f"--rollout-threads: must be >= 0, got {args.rollout_threads}"
        raise ScenarioError("--rollout-threads", why)
    if args.max_points is not None and args.max_points < 1:
        raise ScenarioError("--max-points", f"--max-points: must be >= 1, got {args.max_points}")
    if args.map_reduce not in REDUCTIONS:  # argparse checks too; kept for API callers
        raise ScenarioError("--map-reduce", f"--map-reduce: one of {', '.join(REDUCTIONS)}")
    spec = SweepSpec(
        scenario=args.scenario,
        grids=tuple(args.grid),
        sets=tuple(args.set),
        samples=args.samples,
        seed=0 if args.seed is None else args.seed,
    )
    plan = plan_sweep(spec)
    pairs = [parse_map(m, plan.keys) for m in args.map] or default_pairs(plan.keys)
    out = Console(highlight=False, soft_wrap=True)
    workers = local_cores() if args.workers is None else args.workers
    where = f"Dask scheduler {args.scheduler}" if args.scheduler else (
        "this process" if workers == 0 else f"{workers} local worker processes"
    )  # fmt: skip
    columns = (
        TextColumn("sweep {task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
    )
    # One core's raw mj_step on this model, measured before the workers start (throughput.py).
    raw_rate = raw_step_rate(plan.base, *plan.scenarios[:1])
    counts: dict[str, int] = {}
    with Progress(*columns, console=out, disable=args.quiet) as bar:
        task = bar.add_task("", total=len(plan.points))

        def on_start(sweep_dir: Path, n_done: int, n_points: int) -> None:
            out.print(
                f"sweep {plan.base.name}: {n_points} points "
                f"({'random, seed ' + str(spec.seed) if spec.samples else 'full factorial'}: "
                f"{', '.join(a.text for a in plan.axes)}), {n_done} already in {sweep_dir}; "
                f"running on {where}"
            )
            bar.update(task, completed=n_done)

        def on_row(row: dict[str, Any], n_done: int, n_points: int) -> None:
            counts[row["verdict"]] = counts.get(row["verdict"], 0) + 1
            text = " ".join(f"{v} {n}" for v, n in sorted(counts.items()))
            bar.update(task, completed=n_done, description=text)

        result = run_sweep(
            plan,
            Path(args.out) if args.out else None,
            workers=workers,
            scheduler=args.scheduler,
            max_points=args.max_points,
            rollout_threads=args.rollout_threads,
            on_start=on_start,
            on_row=on_row,
        )
    verdicts = ", ".join(f"{v} {n}" for v, n in result.counts.items()) or "none"
    out.print(
        f"{result.n_done}/{result.n_points} points in the table ({result.n_new} run now, "
        f"{result.wall_time_s:.1f} s); verdicts: {verdicts}"
    )
    out.print(f"table: {result.table}")
    if result.n_new:
        cores = 1 if workers == 0 and not args.scheduler else max(workers, 1)
        rate = Throughput(result.n_new, result.n_steps_new, wall_s(), cores, raw_rate)
        out.print(rate.line())
    for note in result.notes:
        out.print(f"note: {note}")
    if result.interrupted:
        out.print(f"interrupted; resume with: {_resume_hint(args, result.sweep_dir)}")
        return EXIT_INTERRUPTED
    if not args.no_maps and result.n_done:
        for path in make_maps(result.sweep_dir, pairs, reduce=args.map_reduce):
            out.print(f"map: {path}")
    stale = _rows_without_rho(result.sweep_dir)
    if stale:
        out.print(
            f"note: {stale} rows have no spectral radius although dualarm_sim.linearize is "
            "installed now (they were run before it was); a new sweep directory computes it"
        )
    if not result.complete:
        out.print(f"{result.n_points - result.n_done} points missing; run again with "
                  f"--out {result.sweep_dir} to add them")  # fmt: skip
    failed = _failed_points(result.sweep_dir, plan.keys)
    if failed:
        from rich.markup import escape

        for line in failed[:MAX_SHOWN_FAILURES]:
            out.print(f"failed: {escape(line)}")
        more = len(failed) - MAX_SHOWN_FAILURES
        tail = f" ({more} more not shown; see {result.table})" if more > 0 else ""
        out.print(f"dualarm sweep: {len(failed)} of {result.n_done} points failed{tail}")
        return EXIT_FAILED_POINTS
    return EXIT_OK


def add_sweep_parser(sub: Any) -> argparse.ArgumentParser:
    """Register ``dualarm sweep`` on the CLI's subparsers."""
    p = sub.add_parser(
        "sweep",
        help="run a scenario over a parameter grid; table + stability maps",
        description="Run a scenario at every point of a parameter grid (or at seeded random "
        "samples) in parallel; write sweep.csv (one row per point, appended as points "
        "finish), sweep.json (the spec) and stability maps. Rerun with --out DIR to resume.",
    )
    p.add_argument("scenario", metavar="SCENARIO", help="shipped name or .toml path")
    p.add_argument(
        "--grid", action="append", default=[], required=True, metavar="KEY=SPEC",
        help="a swept key: KEY=LO:HI:logN, KEY=LO:HI:linN or KEY=V1,V2,... (repeatable; "
        "full factorial over all of them)",
    )  # fmt: skip
    p.add_argument(
        "--set", action="append", default=[], metavar="KEY.PATH=VALUE",
        help="override a field of the base scenario (repeatable)",
    )  # fmt: skip
    p.add_argument("--samples", type=int, metavar="N", help="N seeded random points instead")
    p.add_argument("--seed", type=int, metavar="S", help="seed of --samples (default 0)")
    p.add_argument("--out", metavar="DIR", help="sweep directory (default logs/sweeps/"
                   "<scenario>/<UTC time>/); an existing sweep there is resumed")  # fmt: skip
    p.add_argument(
        "--workers", type=int, metavar="N",
        help="local worker processes (default: every core; 0 = run in this process)",
    )  # fmt: skip
    p.add_argument(
        "--scheduler", metavar="ADDRESS",
        help="run on this Dask scheduler (tcp://host:port), or 'local' for a LocalCluster "
        "of --workers processes",
    )  # fmt: skip
    p.add_argument("--max-points", type=int, metavar="K", help="stop after K new points")
    p.add_argument(
        "--rollout-threads", type=int, metavar="T",
        help="step compiled-backend points in groups with mujoco.batch on T threads per "
        "worker (default: cores / workers; 0 = one runner.run per point)",
    )  # fmt: skip
    p.add_argument(
        "--map", action="append", default=[], metavar="X,Y",
        help="draw a stability map over two swept keys (repeatable; default: the first two)",
    )  # fmt: skip
    p.add_argument(
        "--map-reduce", choices=("worst", "first"), default="worst",
        help="with more than two swept axes: worst verdict over the others, or slice at "
        "their first values (default worst)",
    )  # fmt: skip
    p.add_argument("--no-maps", action="store_true", help="do not draw maps")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_sweep)
    return p
