"""``dualarm linearize``: the report (`print_report`), the command and its parser."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

from dualarm_sim.linearize.api import linearize
from dualarm_sim.linearize.compare import agrees, agrees_outcome, simulate
from dualarm_sim.linearize.jacobians import FD_EPS
from dualarm_sim.linearize.results import METHODS, Linearization, Mode, _json_safe
from dualarm_sim.scenario import load_scenario


def _describe_mode(m: Mode) -> tuple[str, str]:
    """Two lines about one mode: its eigenvalue numbers, then what it moves."""
    lam, s = m.eigenvalue, m.s
    s_txt = "-inf" if not math.isfinite(s.real) else f"{s.real:.4g}{s.imag:+.4g}j"
    zeta = "n/a" if not math.isfinite(m.damping_ratio) else f"{m.damping_ratio:.3g}"
    first = (
        f"|lambda| {m.magnitude:.9f} (lambda {lam.real:.6f}{lam.imag:+.6f}j, "
        f"+-{m.uncertainty:.1g}), s {s_txt} 1/s, f {m.frequency_hz:.4g} Hz, zeta {zeta}"
        + (", neutral" if m.neutral else "")
    )
    joints = ", ".join(f"{n} {100 * w:.0f}%" for n, w in m.joints)
    tool = ", ".join(f"{n} {a:.2g}" for n, a in m.tool)
    return first, f"joints {joints}; tool {tool}"


def print_report(lin: Linearization, n_modes: int = 8, out: Any = None) -> None:
    """Rich tables: summary, the most dangerous / slowest / neutral modes in full, then the
    top ``n_modes`` modes by |lambda|, one line each."""
    from rich.console import Console
    from rich.table import Table

    out = out or Console(highlight=False, soft_wrap=True)
    colour = {"stable": "green", "unstable": "red"}.get(lin.verdict, "yellow")
    t = Table(show_header=False, box=None)
    verdict = f"[bold {colour}]{lin.verdict}[/]"
    if lin.verdict == "unstable":
        verdict += f" (rho exceeds 1 by {-lin.margin:.3g})"
    elif lin.verdict == "stable":
        verdict += f" (margin 1 - rho = {lin.margin:.3g})"
    else:
        verdict += f" ({len(lin.neutral_modes)} neutral modes)"
    t.add_row("verdict", verdict)
    per = "period" if lin.method == "sampled-augmented" else "step"
    eq = lin.equilibrium
    if eq.found:
        eq_txt = "found"
    elif eq.converged:
        eq_txt = "[bold red]NOT found[/] (Newton converged at a singular point)"
    else:
        eq_txt = "[bold red]NOT found[/] (Newton did not converge: linearised at its last iterate)"
    rows = [
        ("scenario", f"{lin.scenario} ({lin.info['strategy']}, {lin.info['mode']}, "
         f"{lin.info['integrator']}, {lin.info['backend']} backend)"),
        ("method", f"{lin.method}: {METHODS[lin.method]}"),
        ("period T", f"{lin.period_s:.6g} s = {lin.period_steps} x {lin.timestep_s:g} s"
         + (f", output delay {lin.delay_steps} steps" if per == "period" else "")),
        ("state", f"{lin.A.shape[0]} = 2 nv" + (
            f" + {lin.A.shape[0] - 2 * len(lin.qpos)} (sensor chain, delay queue)"
            if lin.A.shape[0] > 2 * len(lin.qpos) else "")),
        (f"spectral radius / {per}", f"{lin.spectral_radius:.12f}"),
        ("growth rate log(rho)/T", f"{lin.growth_rate_per_s:.6g} 1/s"),
        ("equilibrium", f"{eq_txt}: {eq.iterations} Newton steps, max|qacc| "
         f"{lin.qacc_residual:.2g} rad/s^2, sigma_min(J) {eq.sigma_min:.3g}"),
        ("saturated there", ", ".join(eq.saturated) or "none"),
        ("null directions", f"{eq.static_null_directions} (of d qacc / d q)"),
        ("FD error", f"{lin.fd_error:.2g} (||A(eps) - A(2 eps)|| / ||A||, eps {FD_EPS:g})"),
        ("cross-check", "not run" if lin.cross_check is None
         else f"{lin.cross_check:.2g} ({lin.cross_check_method})"),
        ("wall time", f"{lin.wall_time_s * 1e3:.0f} ms"),
    ]  # fmt: skip
    for key, value in rows:
        t.add_row(key, value)
    picked: list[tuple[str, Mode]] = [("most dangerous", lin.most_dangerous)]
    if lin.slowest is not None:
        picked.append(("slowest", lin.slowest))
    picked += [("neutral", m) for m in lin.neutral_modes if m is not lin.most_dangerous]
    for role, m in picked:
        first, second = _describe_mode(m)
        t.add_row(role, first)
        t.add_row("", second)
    out.print(t)
    table = Table(title=f"top {min(n_modes, len(lin.modes))} of {len(lin.modes)} modes")
    for col in ("#", "|lambda|", "f [Hz]", "zeta", "joint", "tool"):
        table.add_column(col, justify="left" if col in ("joint", "tool") else "right")
    for k, m in enumerate(lin.modes[:n_modes]):
        zeta = "n/a" if not math.isfinite(m.damping_ratio) else f"{m.damping_ratio:.3g}"
        table.add_row(
            str(k + 1), f"{m.magnitude:.9f}", f"{m.frequency_hz:.4g}", zeta,
            f"{m.joints[0][0]} {100 * m.joints[0][1]:.0f}%", m.tool[0][0],
        )  # fmt: skip
    out.print(table)


def cmd_linearize(args: argparse.Namespace) -> int:
    """``dualarm linearize``: print the report; --json writes every number."""
    from rich.console import Console

    from dualarm_sim.paths import refuse_bad_output_file
    from dualarm_sim.scenario import DEFAULT_SCENARIO

    if args.json:  # refused before the work, not after it
        refuse_bad_output_file(Path(args.json), "--json")
    scenario = load_scenario(args.scenario or DEFAULT_SCENARIO, args.set)
    lin = linearize(scenario, cross_check=False if args.no_cross_check else None)
    out = Console(highlight=False, soft_wrap=True)
    print_report(lin, n_modes=args.modes, out=out)
    payload = lin.as_dict()
    if args.simulate is not None:
        sim = simulate(scenario, args.simulate if args.simulate > 0 else None)
        ok, ok_outcome = agrees(lin, sim), agrees_outcome(lin, sim)
        keys = ("sim_time_s", "diverged_at_s", "divergence_reason", "saturated_steps",
                "converged_at_s", "stability", "stability_evidence")  # fmt: skip
        payload["simulated"] = {
            "status": sim.status,
            "verdict": sim.verdict,
            "outcome": sim.outcome,
            "late_saturated_fraction": sim.late_saturated,
            "late_speed_ratio": sim.speed_ratio,
            **{k: sim.summary.get(k) for k in keys},
        }
        payload["agrees_with_simulation"] = ok
        payload["agrees_with_simulated_outcome"] = ok_outcome

        def mark(flag: bool) -> str:
            return "[green]agrees[/]" if flag else "[red]disagrees[/]"

        out.print(
            f"simulated {sim.summary['sim_time_s']:g} s: status {sim.status}, verdict "
            f"{sim.verdict}, stability {sim.summary.get('stability')}, outcome {sim.outcome} "
            "(late saturation "
            f"{100 * sim.late_saturated:.0f}%): status {mark(ok)}, outcome {mark(ok_outcome)} "
            f"with '{lin.verdict}'"
        )
    if args.json:
        text = json.dumps(_json_safe(payload), indent=2, allow_nan=False)
        Path(args.json).write_text(text + "\n")
        out.print(f"wrote {args.json}")
    return 0


def add_linearize_parser(sub: Any) -> argparse.ArgumentParser:
    """Register ``dualarm linearize`` on the CLI's subparsers."""
    from dualarm_sim.scenario import DEFAULT_SCENARIO

    p = sub.add_parser(
        "linearize",
        help="closed-loop Jacobian at the equilibrium, its modes and a stability verdict",
        description="Find the closed-loop equilibrium of a scenario (final setpoint), compute "
        "the discrete-time Jacobian of the map the runner iterates (one step, or one control "
        "period with the delay queue), its spectral radius, slowest and most dangerous modes, "
        "and a verdict: stable / marginal / unstable.",
    )
    p.add_argument(
        "scenario", nargs="?", help=f"shipped name or .toml path (default {DEFAULT_SCENARIO})"
    )
    p.add_argument(
        "--set", action="append", default=[], metavar="KEY.PATH=VALUE",
        help="override a scenario field, e.g. --set model.ks=1e6 (repeatable)",
    )  # fmt: skip
    p.add_argument("--json", metavar="OUT", help="write every number (A, modes, ...) here")
    p.add_argument("--modes", type=int, default=8, help="modes to list (default 8)")
    p.add_argument(
        "--simulate", nargs="?", type=float, const=0.0, default=None, metavar="SECONDS",
        help="also run the scenario (its duration, or SECONDS) and compare the outcome",
    )  # fmt: skip
    p.add_argument(
        "--no-cross-check", action="store_true", help="skip the independent cross-check of A"
    )
    p.set_defaults(func=cmd_linearize)
    return p
