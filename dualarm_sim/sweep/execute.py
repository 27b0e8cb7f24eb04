"""Run a sweep: plan and validate the points, run them in parallel, append the table.

`plan_sweep` loads the scenario once per point (the base scenario with the ``--set`` overrides,
then the point's grid values) so every bad key or value is refused, naming the grid key, before
anything runs. `run_sweep` then runs the points that the sweep directory does not hold yet
(compiled points in `mujoco.batch` groups, sweep/rollout.py; others by `runner.run`), and
appends one row per finished point to ``sweep.csv`` (flushed at once, so a killed sweep loses
only the points in flight). ``sweep.json`` is written when the directory is created: the spec
(scenario, --set, grid, sampling), the fully resolved base scenario TOML and the versions.

Resuming: `run_sweep` on a directory that holds a sweep checks that the spec is the same (the
resolved base scenario, the grid axes, the sampling and the MuJoCo version) and refuses a
different one; rows it cannot trust (a truncated last line, status "failed") are dropped and
rerun. If the package's source changed since the sweep started (``source_sha256``), the
result carries a note: rows from before and after may differ.

Backends, chosen by `run_sweep`'s ``workers`` and ``scheduler``:

* local processes (default): a ``ProcessPoolExecutor`` of ``workers`` spawned processes
  (default: every core this process may use). Workers live for the whole sweep: each imports
  the package once and builds what does not depend on the point (the controller registry,
  the linearizer) once, no plotting or sink module; the model is built once per point
  (setup_run ~15 ms, reused by a rolled-out point's linearisation; 10 s of physics ~0.35 s).
* ``workers=0``: in this process, one point after another (debugging, tiny sweeps).
* ``scheduler=ADDRESS``: a Dask cluster (``distributed.Client(ADDRESS)``); ``"local"`` starts
  a ``LocalCluster`` of ``workers`` single-threaded processes for this sweep. Points go to
  the workers pickled (a `Scenario` is plain data), so workers need the package but not the
  scenario files.

MuJoCo's control callback is process-global, so two runs in one process at once (a Dask
worker with several threads, or a threaded LocalCluster) would drive each other's models:
`run_point` holds a process-wide lock around each run.

Columns of ``sweep.csv``: ``point_id``, one per grid key (the value, as TOML; strings bare),
then `RESULT_COLUMNS`. ``verdict`` is the energy monitor's (certified, consistent, indefinite,
violated, inconclusive, diverged), or ``error`` when the point could not run (column ``error`` says
why). ``status`` is the run's (completed, diverged), ``error`` (refused by the build: a
result, kept) or ``failed`` (an internal error: rerun when the sweep is resumed).
``spectral_radius`` and ``linearized_verdict`` are `dualarm_sim.linearize.linearize`'s for
the point's scenario (imported lazily, once per worker); they stay empty, never estimated,
when that module is not installed or fails for the point (its reason goes in ``error``).
``wall_time_s`` is the point's whole cost in its worker (build, run, verdict,
linearization). Floats are written as Python's shortest round-trip repr: a resumed sweep's
table equals an uninterrupted one's bit for bit.
"""

from __future__ import annotations

import csv
import hashlib
import importlib.util
import io
import json
import os
import platform
import threading
import time
import uuid
from collections import Counter
from collections.abc import Callable, Generator, Iterable, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import dualarm_sim.paths as paths
from dualarm_sim.scenario import Scenario, ScenarioError, load_scenario, scenario_to_toml
from dualarm_sim.sweep.grid import (
    GridAxis,
    Point,
    cell_text,
    factorial_points,
    parse_grids,
    sample_points,
)

SWEEP_FORMAT = 1
TABLE_NAME = "sweep.csv"
HEADER_NAME = "sweep.json"
# Summary keys copied into the table, in column order.
SUMMARY_COLUMNS = (
    "verdict",
    "status",
    "converged_at_s",
    "max_dVdt",
    "final_internal_force_N",
    "audit_residual_rel_rms",
    "V_hessian_min_eig",
    "saturated_steps",
    "diverged_at_s",
)
RESULT_COLUMNS = (
    *SUMMARY_COLUMNS[:2],
    "spectral_radius",
    "linearized_verdict",
    *SUMMARY_COLUMNS[2:],
    "wall_time_s",
    "error",
)
ERROR = "error"  # verdict of a point that could not run; status when the build refused it
FAILED = "failed"  # status of a point whose run raised an internal error (rerun on resume)


# --------------------------------------------------------------------------------- the plan
@dataclass(frozen=True)
class SweepSpec:
    """What to sweep. ``scenario``: shipped name or .toml path; ``grids``: ``--grid`` texts;
    ``sets``: ``--set`` overrides of the base scenario; ``samples``: draw that many random
    points (seeded by ``seed``) instead of the full factorial."""

    scenario: str
    grids: tuple[str, ...]
    sets: tuple[str, ...] = ()
    samples: int | None = None
    seed: int = 0


@dataclass
class SweepPlan:
    """A validated sweep: the base scenario, the axes and every point's scenario."""

    spec: SweepSpec
    base: Scenario
    axes: list[GridAxis]
    points: list[Point]
    scenarios: list[Scenario]

    @property
    def keys(self) -> list[str]:
        return [a.key for a in self.axes]

    @property
    def columns(self) -> list[str]:
        return ["point_id", *self.keys, *RESULT_COLUMNS]

    def identity(self) -> dict[str, Any]:
        """What a resumed sweep must share with the one in the directory."""
        import mujoco

        return {
            "format": SWEEP_FORMAT,
            "scenario": self.base.name,
            "base_scenario_toml": scenario_to_toml(self.base),
            "grid": [a.to_dict() for a in self.axes],
            "sampling": self.sampling(),
            "columns": self.columns,
            "mujoco_version": mujoco.__version__,
        }

    def sampling(self) -> dict[str, Any]:
        if self.spec.samples is None:
            return {"mode": "factorial", "n_points": len(self.points)}
        return {"mode": "random", "n_points": len(self.points), "seed": self.spec.seed}

    def header(self) -> dict[str, Any]:
        """sweep.json: the identity plus how it was asked for and the versions."""
        from dualarm_sim.runner import versions

        out = self.identity()
        out.update(
            scenario_source=self.spec.scenario,
            sets=list(self.spec.sets),
            grid_args=list(self.spec.grids),
            created_utc=datetime.now(UTC).isoformat(timespec="seconds"),
            linearize_available=linearize_available(),
            source_sha256=source_fingerprint(),
            versions={
                **versions(),
                "python": platform.python_version(),
                **_optional_versions("dask", "distributed"),
            },
        )
        return out


def _optional_versions(*names: str) -> dict[str, str]:
    from importlib.metadata import PackageNotFoundError, version

    out = {}
    for name in names:
        try:
            out[f"{name}_version"] = version(name)
        except PackageNotFoundError:
            out[f"{name}_version"] = "not installed"
    return out


def source_fingerprint() -> str:
    """sha256 of the package's Python sources: tells a resumed sweep whether the code that
    made its earlier rows is the code running now (sweep.json, ``source_sha256``)."""
    root = Path(__file__).resolve().parent.parent
    digest = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        digest.update(path.relative_to(root).as_posix().encode() + b"\0")
        digest.update(path.read_bytes())
    return digest.hexdigest()


def linearize_available() -> bool:
    """Whether `dualarm_sim.linearize` exists (found without importing it)."""
    return importlib.util.find_spec("dualarm_sim.linearize") is not None


def _culprit(field_path: str, axes: Sequence[GridAxis]) -> GridAxis | None:
    """The grid axis an error's key path belongs to (the key itself, below or above it)."""
    for axis in axes:
        k = axis.key
        if field_path == k or field_path.startswith((k + ".", k + "[")):
            return axis
        if field_path and k.startswith(field_path + "."):
            return axis  # e.g. an unknown table "modle" for the key "modle.ks"
    return None


def plan_sweep(spec: SweepSpec) -> SweepPlan:
    """Parse the grid, enumerate the points and load every point's scenario.

    Raises ScenarioError with a one-line message before anything runs: a malformed grid, a
    bad ``--set``, or a point whose scenario is refused (the message names the grid key).
    """
    axes = parse_grids(spec.grids)
    base = load_scenario(spec.scenario, spec.sets)
    if spec.samples is None:
        points = factorial_points(axes)
    else:
        points = sample_points(axes, spec.samples, spec.seed)
    scenarios = []
    for point in points:
        try:
            scenarios.append(load_scenario(spec.scenario, [*spec.sets, *point.overrides(axes)]))
        except ScenarioError as err:
            axis = _culprit(err.field, axes)
            if axis is not None:
                value = cell_text(point.values[axes.index(axis)])
                raise ScenarioError("--grid", f"--grid {axis.key}={value}: {err}") from None
            where = ", ".join(f"{k}={v}" for k, v in point.cells(axes).items())
            raise ScenarioError("--grid", f"--grid point {point.id} ({where}): {err}") from None
    return SweepPlan(spec=spec, base=base, axes=axes, points=points, scenarios=scenarios)


# ------------------------------------------------------------------------------- one point
_RUN_LOCK = threading.Lock()  # MuJoCo's control callback is process-global: one run at once
_NOT_LOADED = object()
_linearize: Any = _NOT_LOADED


def _linearizer() -> Callable[..., Any] | None:
    """`dualarm_sim.linearize.linearize`, imported once per process; None if absent."""
    global _linearize
    if _linearize is _NOT_LOADED:
        try:
            from dualarm_sim.linearize import linearize
        except ModuleNotFoundError as err:
            if err.name != "dualarm_sim.linearize":
                raise
            _linearize = None
        else:
            _linearize = linearize
    return _linearize


def _one_line(err: BaseException) -> str:
    text = " ".join(str(err).split())
    return f"{type(err).__name__}: {text}"[:300] if not isinstance(err, ScenarioError) else text


def worker_init() -> None:
    """Import and build, once per worker process, what every point needs."""
    import dualarm_sim.runner  # noqa: F401  (MuJoCo, the monitor, the controllers)
    from dualarm_sim.controllers import controller_class

    for name in ("pp", "pf"):
        controller_class(name)
    try:
        _linearizer()
    except Exception:  # a broken linearizer is reported per point by run_point
        pass


def _exit_with_parent(parent: int, period_s: float = 1.0) -> None:
    """Watchdog of a pool worker: exit once the sweep process that started it is gone (a
    killed sweep would otherwise leave its workers waiting on their task queue forever)."""
    while True:
        time.sleep(period_s)
        if os.getppid() != parent:
            os._exit(1)


def pool_worker_init() -> None:
    """`worker_init` for a local pool worker, plus its parent watchdog."""
    worker_init()
    watchdog = threading.Thread(
        target=_exit_with_parent, args=(os.getppid(),), name="sweep-parent-watchdog", daemon=True
    )
    watchdog.start()


def _add_linearization(
    row: dict[str, Any], scenario: Scenario, errors: list[str], setup: Any = None
) -> None:
    """The point's spectral radius and linearised verdict into ``row`` (or why not)."""
    try:
        linearize = _linearizer()
        if linearize is not None:
            reuse = setup is not None and "setup" in (linearize.__kwdefaults__ or {})  # its build
            lin = linearize(scenario, setup=setup) if reuse else linearize(scenario)
            row["spectral_radius"] = float(lin.spectral_radius)
            row["linearized_verdict"] = str(lin.verdict)
    except Exception as err:
        errors.append("linearize: " + _one_line(err))


def run_point(scenario: Scenario) -> dict[str, Any]:
    """Run one point and return its `RESULT_COLUMNS` (None where a value is unknown).

    The run is in memory (`dualarm_sim.run`, no sinks). A point the build
    refuses (ScenarioError: an unreachable target, a singular start) gets verdict and status
    "error"; one whose run raises anything else gets verdict "error" and status "failed" (a
    bug: kept in the table to be seen, rerun on resume). The reason goes in "error". A
    failing linearization keeps the run's results and puts its reason in "error".
    """
    from dualarm_sim.api import run

    row: dict[str, Any] = dict.fromkeys(RESULT_COLUMNS)
    errors = []
    with _RUN_LOCK:
        t0 = time.perf_counter()  # not counting the wait for another thread's run
        try:
            summary = run(scenario, keep_series=False).summary  # in memory, bounded: no sinks
        except ScenarioError as err:  # the build refuses this point: a result
            row.update(verdict=ERROR, status=ERROR)
            errors.append(_one_line(err))
        except Exception as err:  # a bug or a crash: shown, and rerun on resume
            row.update(verdict=ERROR, status=FAILED)
            errors.append(_one_line(err))
        else:
            row.update({key: summary.get(key) for key in SUMMARY_COLUMNS})
            row["steps"] = summary["steps"]  # for the throughput report, not the table
        if row["status"] not in (ERROR, FAILED):
            _add_linearization(row, scenario, errors)
        row["wall_time_s"] = time.perf_counter() - t0
    row["error"] = "; ".join(errors) or None
    return row


# ------------------------------------------------------------------------------- the table
def _cell(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, float | int) and not isinstance(v, bool):
        return repr(float(v)) if isinstance(v, float) else str(int(v))
    if hasattr(v, "item"):  # a numpy scalar
        return _cell(v.item())
    return cell_text(v)


def _line(values: Iterable[Any]) -> str:
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerow([_cell(v) for v in values])
    return buf.getvalue()


def read_table(sweep_dir: Path) -> tuple[dict[str, Any], list[dict[str, str]]]:
    """sweep.json and the rows of sweep.csv (cells as text, "" = none), in file order.

    A last line without its newline (a sweep killed while writing) is left out.
    """
    sweep_dir = Path(sweep_dir)
    header = json.loads((sweep_dir / HEADER_NAME).read_text())
    text = (sweep_dir / TABLE_NAME).read_text() if (sweep_dir / TABLE_NAME).exists() else ""
    if text and not text.endswith("\n"):
        text = text[: text.rfind("\n") + 1]
    rows = list(csv.reader(io.StringIO(text)))
    if not rows:
        return header, []
    columns = rows[0]
    return header, [dict(zip(columns, r, strict=True)) for r in rows[1:] if len(r) == len(columns)]


def default_sweep_dir(scenario_name: str) -> Path:
    """logs/sweeps/<scenario>/<UTC time>/ (a suffix keeps two sweeps in one second apart)."""
    stamp = datetime.now(UTC).strftime("%Y-%m-%dT%H-%M-%SZ")
    base = paths.logs_dir() / "sweeps" / scenario_name / stamp
    candidate, n = base, 1
    while candidate.exists():
        candidate, n = base.with_name(f"{stamp}-{n}"), n + 1
    return candidate


def _differences(old: dict[str, Any], new: dict[str, Any]) -> list[str]:
    names = {"base_scenario_toml": "resolved base scenario (--set or the scenario file)"}
    return [names.get(k, k) for k in new if old.get(k) != new[k]]


def open_sweep_dir(
    plan: SweepPlan, out_dir: Path | None, notes: list[str] | None = None
) -> tuple[Path, dict[int, dict]]:
    """Create the sweep directory, or reopen one holding the same sweep; returns it and the
    rows it already holds by point id. Refuses (ScenarioError on "--out") a different sweep;
    appends to ``notes`` what a resumed sweep should know (the package source changed)."""
    sweep_dir = default_sweep_dir(plan.base.name) if out_dir is None else Path(out_dir)
    paths.refuse_file_in_path(sweep_dir, "--out")
    header_path, table_path = sweep_dir / HEADER_NAME, sweep_dir / TABLE_NAME
    if not header_path.exists():
        if table_path.exists():
            raise ScenarioError(
                "--out", f"--out {sweep_dir}: holds {TABLE_NAME} but no {HEADER_NAME}; "
                "choose a new directory",
            )  # fmt: skip
        sweep_dir.mkdir(parents=True, exist_ok=True)
        header_path.write_text(json.dumps(plan.header(), indent=2) + "\n")
        table_path.write_text(_line(plan.columns))
        return sweep_dir, {}
    try:
        old = json.loads(header_path.read_text())
    except (OSError, json.JSONDecodeError) as err:
        raise ScenarioError(
            "--out", f"--out {sweep_dir}: unreadable {HEADER_NAME}: {err}"
        ) from None
    new = plan.identity()
    differ = _differences(old, new)
    if differ:
        raise ScenarioError(
            "--out", f"--out {sweep_dir}: holds a different sweep ({', '.join(differ)} "
            "differ); resume with the same scenario, --set, --grid and --samples/--seed, or "
            "choose a new directory",
        )  # fmt: skip
    if notes is not None and old.get("source_sha256") not in (None, source_fingerprint()):
        notes.append(
            "the dualarm_sim source changed since this sweep started: rows run before and "
            "after may differ (sweep.json source_sha256 is the first run's)"
        )
    _, rows = read_table(sweep_dir)
    by_id = {p.id: p for p in plan.points}
    done: dict[int, dict] = {}
    for row in rows:
        try:
            point = by_id[int(row["point_id"])]
        except (KeyError, ValueError):
            continue
        if row.get("status") in ("", "interrupted", FAILED) or point.id in done:
            continue
        if any(row.get(k) != v for k, v in point.cells(plan.axes).items()):
            raise ScenarioError(
                "--out", f"--out {sweep_dir}: {TABLE_NAME} row {point.id} does not match the "
                "grid; choose a new directory",
            )  # fmt: skip
        done[point.id] = row
    # Rewrite the table from the rows kept (drops a truncated line before appending to it).
    tmp = table_path.with_suffix(".csv.tmp")
    tmp.write_text(
        _line(plan.columns) + "".join(_line(r[c] for c in plan.columns) for r in done.values())
    )
    os.replace(tmp, table_path)
    return sweep_dir, done


# ------------------------------------------------------------------------------- backends
Task = tuple[Point, Scenario]
Results = Generator[tuple[Point, dict[str, Any]], None, None]


def _run_inline(tasks: list[Task], threads: int = 0) -> Results:
    from dualarm_sim.sweep.rollout import groups

    worker_init()
    if threads:
        for group in groups(tasks, threads, 1):
            rows = _run_group([s for _, s in group], threads)
            yield from zip([p for p, _ in group], rows, strict=True)
        return
    for point, scenario in tasks:
        yield point, run_point(scenario)


def _run_group(scenarios: Sequence[Scenario], nthread: int) -> list[dict[str, Any]]:
    """`run_point`'s rows (the same columns and errors) for points stepped as one batch."""
    from dualarm_sim.build import setup_run
    from dualarm_sim.sweep.rollout import roll_out_setups

    t0 = time.perf_counter()
    rows: list[dict[str, Any]] = [dict.fromkeys(RESULT_COLUMNS) for _ in scenarios]
    errors: list[list[str]] = [[] for _ in scenarios]
    setups: dict[int, Any] = {}
    for i, scenario in enumerate(scenarios):
        try:
            setups[i] = setup_run(scenario)
        except ScenarioError as err:  # the build refuses this point: a result
            rows[i].update(verdict=ERROR, status=ERROR)
            errors[i].append(_one_line(err))
    build = (time.perf_counter() - t0) / len(scenarios)
    try:
        summaries = roll_out_setups(list(setups.values()), nthread)
    except Exception:  # a bug or a crash: each point once more on its own, to be seen
        return [run_point(s) for s in scenarios]
    for i, summary in zip(setups, summaries, strict=True):
        rows[i].update({key: summary.get(key) for key in SUMMARY_COLUMNS})
        t1 = time.perf_counter()
        _add_linearization(rows[i], scenarios[i], errors[i], setups[i])
        rows[i]["wall_time_s"] = build + summary["wall_time_s"] + time.perf_counter() - t1
    for row, why in zip(rows, errors, strict=True):
        row["error"] = "; ".join(why) or None
        if row["wall_time_s"] is None:
            row["wall_time_s"] = build
    return rows


def _run_pool(tasks: list[Task], workers: int, threads: int = 0) -> Results:
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    from dualarm_sim.sweep.rollout import groups

    pool = ProcessPoolExecutor(
        max_workers=workers,
        mp_context=multiprocessing.get_context("spawn"),
        initializer=pool_worker_init,
    )
    futures: dict[Any, Any] = {}
    try:
        if threads:  # groups of points, each one rollout on `threads` threads
            batches = groups(tasks, threads, workers)
            futures = {pool.submit(_run_group, [s for _, s in g], threads): g for g in batches}
            for future in as_completed(futures):
                yield from zip([p for p, _ in futures[future]], future.result(), strict=True)
            return
        futures = {pool.submit(run_point, scenario): point for point, scenario in tasks}
        for future in as_completed(futures):
            yield futures[future], future.result()
    finally:
        for future in futures:
            future.cancel()
        pool.shutdown(wait=True, cancel_futures=True)


def _run_dask(tasks: list[Task], address: str, workers: int) -> Results:
    from distributed import Client, LocalCluster, as_completed

    cluster = None
    if address == "local":
        cluster = LocalCluster(
            n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None
        )
        address = cluster.scheduler_address
    client = Client(address)
    futures = []
    try:
        client.run(worker_init)
        token = uuid.uuid4().hex[:8]
        by_key = {}
        for point, scenario in tasks:
            future = client.submit(run_point, scenario, key=f"sweep-{token}-{point.id}")
            by_key[future.key] = point
            futures.append(future)
        for future in as_completed(futures):
            yield by_key[future.key], future.result()
    finally:
        if futures:
            client.cancel(futures)
        client.close()
        if cluster is not None:
            cluster.close()


def local_cores() -> int:
    """Cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


# ------------------------------------------------------------------------------- the sweep
@dataclass
class SweepResult:
    """What `run_sweep` did. ``counts``: verdicts over the whole table; ``n_new``: points
    run by this call; ``complete``: every point is in the table."""

    sweep_dir: Path
    n_points: int
    n_done: int
    n_new: int
    interrupted: bool
    counts: dict[str, int] = field(default_factory=dict)
    wall_time_s: float = 0.0
    notes: list[str] = field(default_factory=list)
    n_steps_new: int = 0
    """Physics steps run by this call's points (completed, or up to a divergence)."""

    @property
    def complete(self) -> bool:
        return self.n_done == self.n_points

    @property
    def table(self) -> Path:
        return self.sweep_dir / TABLE_NAME


def run_sweep(
    plan: SweepPlan,
    out_dir: Path | None = None,
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    max_points: int | None = None,
    rollout_threads: int | None = None,
    on_start: Callable[[Path, int, int], None] | None = None,
    on_row: Callable[[dict[str, Any], int, int], None] | None = None,
) -> SweepResult:
    """Run the plan's points missing from the sweep directory (`open_sweep_dir`).

    ``workers``: local processes (default: every usable core; 0 = this process); with
    ``scheduler`` (a Dask scheduler address, or "local") the points go to that cluster.
    ``rollout_threads``: local points are stepped in groups by `mujoco.batch` on this many
    threads per worker (sweep/rollout.py; default: the cores per worker; 0 = one
    `runner.run` per point). ``max_points``: stop after that many new points (the rest stay
    missing: a way to split a sweep, and the tests' interruption).
    ``on_start(sweep_dir, n_done, n_points)`` once the directory is open;
    ``on_row(row, n_done, n_points)`` after each point. Ctrl-C stops the sweep with
    ``interrupted`` set; the table then holds every finished point.
    """
    t0 = time.perf_counter()
    n_workers = local_cores() if workers is None else workers
    if n_workers < 0:
        raise ScenarioError("--workers", f"--workers: must be >= 0, got {n_workers}")
    if rollout_threads is not None and rollout_threads < 0:
        why = f"--rollout-threads: must be >= 0, got {rollout_threads}"
        raise ScenarioError("--rollout-threads", why)
    notes: list[str] = []
    sweep_dir, done = open_sweep_dir(plan, out_dir, notes)
    if on_start is not None:
        on_start(sweep_dir, len(done), len(plan.points))
    todo = [(p, s) for p, s in zip(plan.points, plan.scenarios, strict=True) if p.id not in done]
    if max_points is not None:
        todo = todo[: max(max_points, 0)]
    n_new, n_steps, interrupted = 0, 0, False
    scenario_of = {p.id: s for p, s in todo}
    if todo:
        threads = rollout_threads
        if threads is None:
            threads = max(1, local_cores() // max(n_workers, 1))
        if scheduler:
            results = _run_dask(todo, scheduler, max(n_workers, 1))
        elif n_workers == 0:
            results = _run_inline(todo, threads)
        else:
            results = _run_pool(todo, min(n_workers, len(todo)), threads)
        columns = plan.columns
        try:
            with open(sweep_dir / TABLE_NAME, "a", newline="") as table:
                for point, result in results:
                    if result["status"] == "interrupted":
                        interrupted = True  # Ctrl-C reached the worker: the point is not done
                        continue
                    row = {"point_id": point.id, **point.cells(plan.axes), **result}
                    table.write(_line(row[c] for c in columns))
                    table.flush()
                    done[point.id] = {c: _cell(row[c]) for c in columns}
                    n_new += 1
                    n_steps += _steps_run(scenario_of[point.id], result)
                    if on_row is not None:
                        on_row(row, len(done), len(plan.points))
        except KeyboardInterrupt:
            interrupted = True
        finally:
            results.close()
    if len(done) == len(plan.points) and not interrupted:
        _sort_table(sweep_dir, plan, done)
    counts = Counter(r["verdict"] for r in done.values())
    return SweepResult(
        sweep_dir=sweep_dir,
        n_points=len(plan.points),
        n_done=len(done),
        n_new=n_new,
        interrupted=interrupted,
        counts=dict(sorted(counts.items())),
        wall_time_s=time.perf_counter() - t0,
        notes=notes,
        n_steps_new=n_steps,
    )


def _steps_run(scenario: Scenario, row: dict[str, Any]) -> int:
    """Physics steps a finished point ran (to its divergence, if it diverged; 0 if refused)."""
    h = scenario.model.timestep
    if row["status"] == "completed":
        return round(scenario.run.duration / h)
    if row["status"] == "diverged" and row["diverged_at_s"] is not None:
        return round(float(row["diverged_at_s"]) / h)
    return 0


def _sort_table(sweep_dir: Path, plan: SweepPlan, done: dict[int, dict]) -> None:
    """A complete table is rewritten in point-id order (atomically)."""
    path = sweep_dir / TABLE_NAME
    tmp = path.with_suffix(".csv.tmp")
    tmp.write_text(
        _line(plan.columns) + "".join(_line(done[i][c] for c in plan.columns) for i in sorted(done))
    )
    os.replace(tmp, path)
