"""``dualarm margin``: the stability boundary along one parameter (`margin`), printed, as
JSON and as a picture (rho against the parameter with the boundary, `sweep.maps.plot_margin`).
Exit 0 when a boundary was found, 3 when no crossing lies in the range, 2 on bad input
(ScenarioError, handled by the CLI)."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

from dualarm_sim.linearize.margin import (
    CONFIRM_OFFSET,
    DEFAULT_RANGE_FACTOR,
    DEFAULT_RTOL,
    SCAN_POINTS,
    Margin,
    _arm,
    _growth,
    margin,
)
from dualarm_sim.scenario import ScenarioError

EXIT_FOUND = 0
EXIT_NO_CROSSING = 3


def _parse_range(text: str | None) -> tuple[float, float] | None:
    if text is None:
        return None
    lo, sep, hi = text.partition(":")
    try:
        if not sep:
            raise ValueError
        return float(lo), float(hi)
    except ValueError:
        raise ScenarioError("--range", f"--range {text!r}: expected LO:HI, e.g. 1e6:1e7") from None


def print_margin(result: Margin, out: Any) -> None:
    """The boundary, its bracket, the critical mode, the simulations, then the scan."""
    from rich.table import Table

    t = Table(show_header=False, box=None)
    t.add_row("scenario", f"{result.scenario} ({result.info.get('strategy')}, "
              f"{result.info.get('mode')}, {result.info.get('integrator')})")  # fmt: skip
    t.add_row("parameter", f"{result.param} in [{result.range[0]:.6g}, {result.range[1]:.6g}]")
    if not result.found:
        t.add_row("boundary", "[bold yellow]no crossing of rho = 1 in the range[/]")
    else:
        assert result.bracket is not None and result.bracket_rho is not None
        t.add_row("boundary", f"[bold]{result.boundary:.6g}[/] (stable {result.stable_side})")
        t.add_row(
            "bracket",
            f"[{result.bracket[0]:.6g}, {result.bracket[1]:.6g}], rho "
            f"{result.bracket_rho[0]:.9f} / {result.bracket_rho[1]:.9f}, "
            f"{result.tolerance}, {result.bisections} bisections",
        )
        m = result.critical_mode
        if m is not None:
            growth = _growth(m, result.critical_period_s)
            joints = ", ".join(f"{n} {100 * w:.0f}%" for n, w in m.joints)
            zeta = "n/a" if not math.isfinite(m.damping_ratio) else f"{m.damping_ratio:.3g}"
            t.add_row(
                "critical mode",
                f"|lambda| {m.magnitude:.9f}, f {m.frequency_hz:.4g} Hz, growth "
                f"{growth:.4g} 1/s, zeta {zeta}; arm {_arm(m)}: {joints}",
            )
        for c, side in zip(result.confirmations, ("inside", "outside"), strict=False):
            t.add_row(
                f"simulated {side}",
                f"{result.param} = {c.value:.6g}: status {c.status}, stability {c.stability}, "
                f"outcome {c.outcome} ({'lost' if c.lost else 'kept'})",
            )
        if result.agrees is not None:
            mark = "[green]agrees[/]" if result.agrees else "[red]disagrees[/]"
            t.add_row("simulation", mark)
    out.print(t)
    scan = Table(title="scan")
    for col in ("value", "rho", "linearised"):
        scan.add_column(col, justify="right")
    for p in result.scan:
        scan.add_row(f"{p.value:.6g}", f"{p.spectral_radius:.9f}", p.verdict)
    out.print(scan)


def cmd_margin(args: argparse.Namespace) -> int:
    """``dualarm margin``: search, print, optionally write JSON; exit 0 / 3."""
    from rich.console import Console

    from dualarm_sim.paths import refuse_bad_output_file
    from dualarm_sim.scenario import DEFAULT_SCENARIO

    for option, value in (("--plot", args.plot), ("--json", args.json)):
        if value:  # refused before the search, not after it
            refuse_bad_output_file(Path(value), option)
    result = margin(
        args.scenario or DEFAULT_SCENARIO,
        args.param,
        overrides=args.set,
        value_range=_parse_range(args.range),
        rtol=args.rtol,
        points=args.points,
        confirm=not args.no_simulate,
        confirm_duration=args.duration,
    )
    out = Console(highlight=False, soft_wrap=True)
    print_margin(result, out)
    if args.json:
        from dualarm_sim.runner import versions

        payload = {**result.as_dict(), **versions()}
        Path(args.json).write_text(json.dumps(payload, indent=2, allow_nan=False) + "\n")
        out.print(f"wrote {args.json}")
    if args.plot:
        draw_margin(result, Path(args.plot), overrides=args.set)
        out.print(f"wrote {args.plot}")
    return EXIT_FOUND if result.found else EXIT_NO_CROSSING


def draw_margin(result: Margin, path: Path, *, overrides: list[str]) -> None:
    """rho [-] against the parameter: every scanned value and the final bracket, rho = 1,
    and the boundary (a vertical line) when one was found; log x when the range spans more
    a decade or more of positive values. Written to ``path`` (PNG)."""
    from dualarm_sim.sweep.maps import plot_margin

    path.parent.mkdir(parents=True, exist_ok=True)
    points = {p.value: p.spectral_radius for p in result.scan}
    if result.bracket is not None and result.bracket_rho is not None:
        points.update(zip(result.bracket, result.bracket_rho, strict=True))
    values = sorted(points)
    lo, hi = result.range
    log_x = lo > 0 and hi / lo >= 10
    caption = f"{result.scenario}; " + (", ".join(overrides) if overrides else "no overrides")
    where = f"boundary {result.boundary:.6g}" if result.boundary is not None else "no crossing"
    plot_margin(
        values, [points[v] for v in values], result.boundary, param=result.param,
        log_x=log_x, title=f"dualarm margin {result.param}: {where}", caption_text=caption,
        out=path,
    )  # fmt: skip


def add_margin_parser(sub: Any) -> argparse.ArgumentParser:
    """Register ``dualarm margin`` on the CLI's subparsers."""
    p = sub.add_parser(
        "margin",
        help="stability boundary along one parameter (spectral radius crossing 1)",
        description="Scan a scenario parameter, bracket where the linearised closed loop's "
        "spectral radius crosses 1, bisect to a tolerance, and confirm by simulating just "
        "inside and just outside. Exit 0: found; 3: no crossing in the range; 2: bad input.",
    )
    p.add_argument("scenario", nargs="?", help="shipped name or .toml path")
    p.add_argument("--param", required=True, metavar="KEY", help="e.g. model.ks, controller.kp")
    p.add_argument(
        "--range", metavar="LO:HI",
        help=f"values to search (default: the scenario's value / {DEFAULT_RANGE_FACTOR:g} to "
        f"x {DEFAULT_RANGE_FACTOR:g})",
    )  # fmt: skip
    p.add_argument(
        "--set", action="append", default=[], metavar="KEY.PATH=VALUE",
        help="override a scenario field (repeatable)",
    )  # fmt: skip
    p.add_argument("--json", metavar="FILE", help="write every number here")
    p.add_argument(
        "--plot", metavar="PNG", help="draw rho against the parameter with the boundary here"
    )
    p.add_argument(
        "--rtol", type=float, default=DEFAULT_RTOL,
        help=f"bisect until the bracket is this narrow, relative (default {DEFAULT_RTOL:g})",
    )  # fmt: skip
    p.add_argument(
        "--points", type=int, default=SCAN_POINTS,
        help=f"scan points across the range (default {SCAN_POINTS})",
    )  # fmt: skip
    p.add_argument(
        "--duration", type=float, default=None,
        help=f"seconds to simulate on each side, {100 * CONFIRM_OFFSET:g}%% beyond the bracket "
        "(default: the scenario's duration)",
    )  # fmt: skip
    p.add_argument("--no-simulate", action="store_true", help="skip the confirming simulations")
    p.set_defaults(func=cmd_margin)
    return p
