"""``dualarm check``: regression check of every scenario's summary against a golden record.

    dualarm check [SCENARIO ...] [--golden DIR] [--update] [--set key.path=value ...] [--all]

Each scenario (all shipped ones by default; names or .toml paths) is run in memory
(`dualarm_sim.run`, no sinks, nothing written), and the metrics of its summary are
compared with ``<golden>/<scenario>.toml`` (default: ``dualarm_sim/golden/``, package data,
for a shipped scenario; ``<the file's directory>/golden/`` for a scenario file)
under the tolerances of `TOLERANCES`, the one table that says how each metric may move and
why. The result is a table (scenario, metric, golden, now, tolerance, pass/FAIL); the exit
status is 1 when any metric is outside its tolerance (a verdict or status change always is),
0 otherwise.

``--update`` rewrites the golden records from the current runs (after a deliberate change) and
prints the unified diff it wrote.

Golden records are small TOML files, one metric per line, with a header recording the
overrides the run used and the versions it was made with. The physics depends on the MuJoCo
version: when the versions differ from the running ones, a warning line says so (a difference
is not a failure by itself; the metrics decide).

Shortened runs: `CHECK_OVERRIDES` can shorten a scenario (e.g. ``run.duration``) so the whole
check fits a CI time budget. The overrides are written into the golden record, and checking
applies the record's overrides (plus any ``--set``), so golden and current runs are always the
same run. ``--update`` records `CHECK_OVERRIDES` plus its ``--set``.
"""

from __future__ import annotations

import argparse
import difflib
import math
import time
import tomllib
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import dualarm_sim.paths as paths
from dualarm_sim.check_tolerances import IGNORED, TOLERANCES, Tolerance
from dualarm_sim.scenario import Scenario, ScenarioError, load_scenario

__all__ = ["CHECK_OVERRIDES", "IGNORED", "TOLERANCES", "Tolerance", "run_check"]

GOLDEN_FORMAT = 1
NONE = "none"  # how None (e.g. converged_at_s of a run that never settles) is written in TOML
# The backend is recorded like a version: the two agree to 1e-9 in every continuous metric
# (tests/test_native.py), but a threshold crossing at round-off level (e.g. sampled_delay's
# first in-hold dV/dt > 0) can land on another step, so a difference is named, not hidden.
VERSION_KEYS = ("dualarm_sim_version", "mujoco_version", "numpy_version", "backend")

# Per-scenario --set overrides applied when making and when checking the golden records, to
# shorten runs if the whole check outgrows its CI budget (~40 s on 2 cores). Today every
# shipped scenario runs at full length: all eight take ~48k physics steps, ~10 s. Shorten only
# with care: a cut run can hide what the shipped one does (before the per-period audit,
# cutting sampled_delay from 3 s to 2 s turned its "violated" at 2.42 s into "certified").
CHECK_OVERRIDES: dict[str, tuple[str, ...]] = {
    "pf_force_step": (),  # 4 s, 4000 steps: force step at 1.5 s, settles at ~3.5 s
    "pf_hold": (),  # 4 s, 4000 steps: settles at ~2.1 s
    "pf_stiff_sensor": (),  # 1 s, 5000 steps of 0.2 ms: never settles within it
    "pp_hold": (),  # 3 s, 3000 steps: settles at ~0.84 s
    "pp_squeeze": (),  # 4 s, 4000 steps: settles at ~1.2 s
    "pp_step": (),  # 4 s, 4000 steps: step at 1 s, settles at ~1.9 s
    "realistic_sensor": (),  # 3 s, 12000 steps of 0.25 ms: seeded sensor noise, violated
    "sampled_delay": (),  # 3 s, 12000 steps of 0.25 ms: consistent (output delay = memory)
    "pp_transport": (),  # 5 s, 5000 steps: path 1-3.5 s, settles at ~4 s
    "pf_transport": (),  # 6.5 s, 6500 steps: path 1-3.5 s, settles at ~6 s
    "pp_hetero_squeeze": (),  # 4 s, 4000 steps: settles at ~1.2 s
}


_AXES = ("x", "y", "z")


def flatten_summary(summary: Mapping[str, Any]) -> dict[str, Any]:
    """The summary's metrics as flat ``name -> scalar`` (vectors per component: ``.x``, dicts
    per key, setpoint jumps as ``setpoint_jumps.count`` and ``setpoint_jumps.<i>.<key>``)."""
    flat: dict[str, Any] = {}
    for key, value in summary.items():
        if key in IGNORED:
            continue
        if key == "setpoint_jumps":
            flat["setpoint_jumps.count"] = len(value)
            for i, jump in enumerate(value):
                for sub, v in jump.items():
                    flat[f"setpoint_jumps.{i}.{sub}"] = v
        elif isinstance(value, Mapping):
            for sub, v in value.items():
                flat[f"{key}.{sub}"] = v
        elif isinstance(value, list | tuple):
            names = _AXES if len(value) == 3 else [str(i) for i in range(len(value))]
            for sub, v in zip(names, value, strict=True):
                flat[f"{key}.{sub}"] = v
        else:
            flat[key] = value
    return flat


def tolerance_key(metric: str) -> str | None:
    """The TOLERANCES row of a flat metric name, or None when the table has none."""
    parts = metric.split(".")
    for key in (f"{parts[0]}.{parts[-1]}", parts[0]):
        if key in TOLERANCES:
            return key
    return None


# ---------------------------------------------------------------------------- golden files
def _toml_value(v: Any) -> str:
    if v is None:
        return f'"{NONE}"'
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        text = format(v, ".12g")  # 12 digits: far below every tolerance, keeps diffs quiet
        return text if any(c in text for c in ".en") else text + ".0"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} to a golden record")


def _toml_key(k: str) -> str:
    return k if k.replace("_", "").isalnum() else f'"{k}"'


def golden_text(
    name: str, overrides: Sequence[str], summary: Mapping[str, Any], command: str | None = None
) -> str:
    """The golden record of one run: header, overrides, versions, then one metric per line.
    ``command``: the command that regenerates it (default ``dualarm check NAME --update``)."""
    lines = [
        f"# Golden record of `dualarm check` for scenario {name!r}: the summary metrics of a",
        "# run with the overrides below. Tolerances and their reasons: TOLERANCES in",
        "# dualarm_sim/check.py. Regenerate after a deliberate change with",
        f"#   {command or f'dualarm check {name} --update'}",
        f"format = {GOLDEN_FORMAT}",
        f"scenario = {_toml_value(name)}",
        f"overrides = {_toml_value(list(overrides))}",
        *(f"{k} = {_toml_value(summary.get(k, 'unknown'))}" for k in VERSION_KEYS),
        "",
        "[metrics]",
    ]
    for key, value in flatten_summary(summary).items():
        if tolerance_key(key) is not None:
            lines.append(f"{_toml_key(key)} = {_toml_value(value)}")
    return "\n".join(lines) + "\n"


@dataclass(frozen=True)
class Golden:
    """A parsed golden record."""

    path: Path
    text: str
    overrides: tuple[str, ...]
    versions: dict[str, str]
    metrics: dict[str, Any]


def read_golden(path: Path) -> Golden | None:
    """The golden record at ``path``, None if there is none; ScenarioError if unreadable."""
    if not path.is_file():
        return None
    text = path.read_text(encoding="utf-8")
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError("--golden", f"{path}: not a golden record: {exc}") from None
    metrics = {k: (None if v == NONE else v) for k, v in raw.get("metrics", {}).items()}
    return Golden(
        path=path,
        text=text,
        overrides=tuple(raw.get("overrides", ())),
        versions={k: str(raw.get(k, "unknown")) for k in VERSION_KEYS},
        metrics=metrics,
    )


# ------------------------------------------------------------------------------ comparison
@dataclass(frozen=True)
class Row:
    """One compared metric."""

    scenario: str
    metric: str
    golden: Any
    now: Any
    tolerance: str
    ok: bool
    note: str = ""


@dataclass
class ScenarioResult:
    """The check of one scenario: its rows and the warnings about its golden record."""

    name: str
    rows: list[Row] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    steps: int = 0
    seconds: float = 0.0

    @property
    def ok(self) -> bool:
        return all(r.ok for r in self.rows)


def compare(name: str, golden: Mapping[str, Any], summary: Mapping[str, Any]) -> list[Row]:
    """Rows comparing the summary with the golden metrics (every golden metric, and every
    current metric the table knows)."""
    now = flatten_summary(summary)
    dt = summary.get("timestep")
    rows: list[Row] = []
    for metric in list(golden) + [m for m in now if m not in golden]:
        key = tolerance_key(metric)
        if key is None:
            continue  # a metric the table does not know: reported by check_scenario
        tol = TOLERANCES[key]
        text = tol.describe(dt if tol.kind == "steps" else None)
        if metric not in now:
            rows.append(Row(name, metric, golden[metric], "(missing)", text, False, "gone"))
        elif metric not in golden:
            rows.append(Row(name, metric, "(missing)", now[metric], text, False, "new: --update"))
        else:
            ok = tol.passes(golden[metric], now[metric], dt)
            rows.append(Row(name, metric, golden[metric], now[metric], text, ok))
    return rows


def _run_summary(scenario: Scenario) -> dict[str, Any]:
    from dualarm_sim.api import run

    return run(scenario, keep_series=False).summary  # in memory, bounded: nothing written


def _version_warnings(name: str, golden: Golden, summary: Mapping[str, Any]) -> list[str]:
    out = []
    for key in VERSION_KEYS:
        was, now = golden.versions.get(key, "unknown"), str(summary.get(key, "unknown"))
        if was != now:
            what = key.removesuffix("_version")
            cause = "backend" if key == "backend" else "version"
            out.append(
                f"{name}: golden made with {what} {was}, running {what} {now} "
                f"(differences may come from the {cause}; not a failure by itself)"
            )
    return out


def _sources(scenarios: Sequence[str]) -> list[tuple[str, str | Path]]:
    shipped = [p.stem for p in sorted(paths.SCENARIOS_DIR.glob("*.toml"))]
    sources: list[str | Path] = list(scenarios) or list(shipped)
    named = []
    seen: dict[str, str] = {}
    for src in sources:
        name = Path(str(src)).stem
        if name in seen:
            raise ScenarioError(
                "scenario", f"two scenarios named {name!r} ({seen[name]}, {src}): one golden each"
            )
        seen[name] = str(src)
        named.append((name, src))
    return named


def is_shipped(source: str | Path) -> bool:
    """Whether ``source`` names a shipped scenario (not a path to a scenario file)."""
    text = str(source)
    return not (isinstance(source, Path) or text.endswith(".toml") or "/" in text or "\\" in text)


def default_golden_dir(source: str | Path) -> Path:
    """Where a scenario's golden record lives without ``--golden``: the package's records for
    a shipped scenario, ``<the file's directory>/golden/`` for a scenario file (never the
    installed package)."""
    return paths.GOLDEN_DIR if is_shipped(source) else Path(source).parent / "golden"


def check_command(
    source: str | Path, golden: Path | None, *, update: bool = False, sets: Sequence[str] = ()
) -> str:
    """The ``dualarm check`` command line for one scenario, as the user can type it."""
    import shlex

    argv = ["dualarm", "check", str(source)]
    if golden is not None:
        argv += ["--golden", str(golden)]
    argv += [x for s in sets for x in ("--set", s)]
    if update:
        argv.append("--update")
    return " ".join(shlex.quote(a) for a in argv)


def check_scenario(
    name: str,
    source: str | Path,
    golden_dir: Path,
    extra: Sequence[str],
    hint_golden: Path | None = None,
) -> ScenarioResult:
    """Run one scenario as its golden record says and compare."""
    result = ScenarioResult(name)
    golden = read_golden(golden_dir / f"{name}.toml")
    base = golden.overrides if golden is not None else CHECK_OVERRIDES.get(name, ())
    scenario = load_scenario(source, [*base, *extra])
    t0 = time.perf_counter()
    summary = _run_summary(scenario)
    result.seconds, result.steps = time.perf_counter() - t0, int(summary.get("steps", 0))
    if golden is None:
        result.warnings.append(
            f"{name}: no golden record at {golden_dir / (name + '.toml')}; create it with: "
            f"{check_command(source, hint_golden, update=True, sets=extra)}"
        )
        result.rows.append(
            Row(name, "(golden record)", "(missing)", summary.get("verdict"), "", False,
                f"run: {check_command(source, hint_golden, update=True, sets=extra)}")
        )  # fmt: skip
        return result
    result.warnings += _version_warnings(name, golden, summary)
    expected = tuple(CHECK_OVERRIDES.get(name, ()))
    recorded = tuple(golden.overrides)
    if recorded[: len(expected)] == expected and len(recorded) > len(expected):
        result.warnings.append(
            f"{name}: golden made with extra --set {list(recorded[len(expected) :])} "
            "(applied here too)"
        )
    elif recorded != expected:
        result.warnings.append(
            f"{name}: golden recorded overrides {list(golden.overrides)}, CHECK_OVERRIDES says "
            f"{list(expected)}; checked with the golden's (--update adopts CHECK_OVERRIDES)"
        )
    if extra:
        result.warnings.append(f"{name}: extra --set {list(extra)} not in the golden record")
    unknown = [
        k
        for k in summary
        if k not in IGNORED
        and any(tolerance_key(m) is None for m in flatten_summary({k: summary[k]}))
    ]
    if unknown:
        result.warnings.append(
            f"{name}: summary keys without a TOLERANCES row, not compared: {', '.join(unknown)}"
        )
    result.rows = compare(name, golden.metrics, summary)
    return result


def update_scenario(
    name: str,
    source: str | Path,
    golden_dir: Path,
    extra: Sequence[str],
    hint_golden: Path | None = None,
) -> tuple[Path, str, str]:
    """Run one scenario with CHECK_OVERRIDES + extra and rewrite its golden record.

    Returns (path, old text, new text); old is "" when there was no record."""
    overrides = [*CHECK_OVERRIDES.get(name, ()), *extra]
    summary = _run_summary(load_scenario(source, overrides))
    path = golden_dir / f"{name}.toml"
    old = path.read_text(encoding="utf-8") if path.is_file() else ""
    command = None if is_shipped(source) else check_command(source, hint_golden, update=True)
    new = golden_text(name, overrides, summary, command)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(new, encoding="utf-8")
    return path, old, new


# --------------------------------------------------------------------------------- output
def _show(v: Any) -> str:
    """A table cell: floats to 9 digits, everything escaped (no rich markup from data)."""
    from rich.markup import escape

    return format(v, ".9g") if isinstance(v, float) else escape(str(v))


def _relative(path: Path) -> Path:
    """``path`` relative to the working directory when it is below it (for diff headers)."""
    try:
        return path.resolve().relative_to(Path.cwd().resolve())
    except ValueError:
        return path


def _diff_name(side: str, path: Path) -> str:
    return str(path) if path.is_absolute() else f"{side}/{path}"


def _console() -> Any:
    import shutil
    import sys

    from rich.console import Console

    # A terminal gets its own width; a pipe or a log gets room for the whole table.
    width = shutil.get_terminal_size((140, 24)).columns if sys.stdout.isatty() else 160
    return Console(highlight=False, width=width)


def _table(results: Iterable[ScenarioResult], show_all: bool) -> Any:
    from rich.table import Table

    table = Table("scenario", "metric", "golden", "now", "tolerance", "result", title=None)
    for col in table.columns[:2]:
        col.no_wrap = True
    for res in results:
        shown = [r for r in res.rows if show_all or not r.ok or r.metric == "verdict"]
        for r in shown:
            mark = "[green]pass[/]" if r.ok else "[bold red]FAIL[/]"
            if r.note:
                mark += f" ({r.note})"
            cells = (r.scenario, r.metric, r.golden, r.now, r.tolerance)
            table.add_row(*map(_show, cells), mark)
        hidden = [r for r in res.rows if r not in shown]
        if hidden:
            table.add_row(res.name, f"{len(hidden)} other metrics", "", "", "", "[green]pass[/]")
    return table


def run_check(
    scenarios: Sequence[str],
    golden_dir: Path | None = None,
    *,
    update: bool = False,
    overrides: Sequence[str] = (),
    show_all: bool = False,
    console: Any = None,
) -> int:
    """The ``dualarm check`` command: 0 if everything passes (or after --update), 1 if not.

    ``golden_dir`` None: each scenario's `default_golden_dir`."""
    out = console if console is not None else _console()
    sources = _sources(scenarios)

    def golden_of(src: str | Path) -> Path:
        return golden_dir if golden_dir is not None else default_golden_dir(src)

    for name, src in sources:  # refuse bad input before running anything
        load_scenario(src, [*CHECK_OVERRIDES.get(name, ()), *overrides])
    if update:
        for name, src in sources:
            path, old, new = update_scenario(name, src, golden_of(src), overrides, golden_dir)
            shown = _relative(path)
            diff = "".join(
                difflib.unified_diff(
                    old.splitlines(keepends=True), new.splitlines(keepends=True),
                    fromfile=_diff_name("a", shown) if old else "/dev/null",
                    tofile=_diff_name("b", shown),
                )
            )  # fmt: skip
            if not diff:
                out.print(f"{path}: unchanged")
            else:
                from rich.text import Text

                out.print(f"{path}: {'updated' if old else 'created'}")
                for line in diff.splitlines():
                    style = "green" if line.startswith("+") else "red" if line[:1] == "-" else ""
                    out.print(Text(line, style=style))
        return 0
    from rich.markup import escape

    results = []
    for name, src in sources:
        results.append(check_scenario(name, src, golden_of(src), overrides, golden_dir))
    for res in results:
        for warning in res.warnings:
            out.print(f"[yellow]warning:[/] {escape(warning)}", soft_wrap=True)  # one line
    out.print(_table(results, show_all))
    failed = [r for res in results for r in res.rows if not r.ok]
    bad = sorted({r.scenario for r in failed})
    steps = sum(r.steps for r in results)
    seconds = sum(r.seconds for r in results)
    n = sum(len(r.rows) for r in results)
    summary = f"{len(results)} scenarios, {n} metrics, {steps} steps in {seconds:.1f} s: "
    if failed:
        by_name = dict(sources)
        dirs = sorted({str(golden_of(by_name[name])) for name in bad})
        srcs = [str(by_name[name]) for name in bad]
        redo = " ".join(["dualarm", "check", *map(_quote, srcs)])
        redo += f" --golden {_quote(str(golden_dir))}" if golden_dir is not None else ""
        out.print(
            f"[bold red]dualarm check: FAILED[/] {summary}{len(failed)} metrics outside "
            f"tolerance in {', '.join(bad)} (golden records: {escape(', '.join(dirs))}; after a "
            f"deliberate change run `{escape(redo)} --update`)",
            soft_wrap=True,  # one line: the command stays whole, copyable as printed
        )
        return 1
    out.print(f"[green]dualarm check: passed[/] {summary}all within tolerance")
    return 0


def _quote(text: str) -> str:
    import shlex

    return shlex.quote(text)


def cmd_check(args: argparse.Namespace) -> int:
    if args.golden:  # a directory (it may not exist yet: --update creates it)
        paths.refuse_file_in_path(Path(args.golden), "--golden")
    return run_check(
        args.scenarios,
        Path(args.golden) if args.golden else None,
        update=args.update,
        overrides=args.set,
        show_all=args.all,
    )


def add_check_parser(sub: Any) -> argparse.ArgumentParser:
    """Register ``dualarm check`` on the CLI's subparsers."""
    p = sub.add_parser(
        "check",
        help="run scenarios and compare their summaries with golden records",
        description="Run scenarios (all shipped by default), compare their summary metrics "
        "with golden records under per-metric tolerances; exit 1 if any is outside. --update "
        "rewrites the records and prints the diff.",
    )
    p.add_argument(
        "scenarios", nargs="*", metavar="SCENARIO",
        help="shipped names or .toml paths (default: every shipped scenario)",
    )  # fmt: skip
    p.add_argument(
        "--golden", metavar="DIR",
        help="golden records (default: the package's for shipped scenarios, "
        "<the file's directory>/golden/ for a scenario file)",
    )  # fmt: skip
    p.add_argument(
        "--update", action="store_true",
        help="rewrite the golden records from the current runs and print the diff",
    )  # fmt: skip
    p.add_argument(
        "--set", action="append", default=[], metavar="KEY.PATH=VALUE",
        help="extra scenario override (repeatable); with --update it is recorded",
    )  # fmt: skip
    p.add_argument("--all", action="store_true", help="show every metric, not only failures")
    p.set_defaults(func=cmd_check)
    return p
