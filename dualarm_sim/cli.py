"""The ``dualarm`` command: run scenarios, inspect the model, list what ships.

Exit status: 0 when a run completes or diverges (the summary's status says which), 2 for bad
input (any `DualArmError`: one line naming the field, nothing written), 130 for Ctrl-C (files
are still written), 1 for internal errors.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

import dualarm_sim.paths as paths
from dualarm_sim.errors import DualArmError
from dualarm_sim.scenario import (
    DEFAULT_SCENARIO,
    Scenario,
    ScenarioError,
    list_scenarios,
    load_scenario,
)

EXIT_OK, EXIT_INTERNAL, EXIT_BAD_INPUT, EXIT_INTERRUPTED = 0, 1, 2, 130


def _console() -> Any:
    from rich.console import Console

    # soft_wrap: long lines are not broken at the terminal width (80 when piped), so the
    # output stays one fact per line for grep and scripts.
    return Console(stderr=False, highlight=False, soft_wrap=True)


def cmd_info(args: argparse.Namespace) -> int:
    """Print the model's key facts for a scenario (default: the default scenario)."""
    import mujoco

    from dualarm_sim.build import scene_params
    from dualarm_sim.kinematics import site_jacobian
    from dualarm_sim.scene import SceneError, build_scene

    scenario = load_scenario(args.scenario or DEFAULT_SCENARIO, args.set)
    try:
        scene = build_scene(scene_params(scenario))
    except SceneError as err:
        raise ScenarioError(err.field, str(err)) from None
    m, p = scene.model, scene.params
    data = scene.make_data()
    out = _console()
    out.print(
        f"[bold]dualarm-sim model[/bold] (scenario {scenario.name}, MuJoCo {mujoco.__version__})"
    )
    out.print(f"  nq = {m.nq}, nv = {m.nv}, nu = {m.nu}, bodies = {m.nbody}, tendons = {m.ntendon}")
    out.print(
        f"  integrator {p.integrator}, timestep {p.timestep:g} s, gravity {p.gravity:g} m/s^2"
    )
    out.print(
        f"  sensor spring: ks = {p.ks:g} N/m, kr = {p.kr:g} N m/rad "
        f"(7 tendons: k_c = {p.spring_k_centre:.6g} N/m, k_o = {p.spring_k_offset:.6g} N/m, "
        f"r = {p.spring_radius:.4g} m)"
    )
    out.print(
        f"  load: {p.load_mass:g} kg bar, {p.load_length:g} m long, radius {p.load_radius:g} m; "
        f"bases {p.base_distance:g} m apart"
    )
    for arm, arm_class in zip(scene.arms, p.arm_classes, strict=True):
        mass = float(m.body_subtreemass[arm.body_ids[0]])
        J = site_jacobian(m, data, arm.tool_site)[:, arm.dof_adr]
        sv = np.linalg.svd(J, compute_uv=False)
        out.print(
            f"  {arm.name:8s}: arm class {arm_class.name} ({arm_class.mjcf.name}), "
            f"moving mass {mass:.3f} kg"
            f"{' (incl. the load)' if arm is scene.leader else ''}, "
            f"q_home = {np.round(data.qpos[arm.qpos_adr], 4).tolist()} rad"
        )
        out.print(
            f"            tool at {np.round(data.site_xpos[arm.tool_site], 4).tolist()} m, "
            f"sigma_min(J) = {sv[-1]:.4f}, cond(J) = {sv[0] / sv[-1]:.4g}, "
            f"manipulability sqrt(det(J J^T)) = {np.prod(sv):.4g}, "
            f"torque limits {arm.torque_limit.tolist()} N m"
        )
    out.print(f"  controller backend: {_backend_line(scenario)}")
    return EXIT_OK


def _backend_line(scenario: Scenario) -> str:
    """Which backend a run of ``scenario`` would use and why (native/backend.py)."""
    from dualarm_sim.controllers import UnknownControllerError, controller_class
    from dualarm_sim.native import plugin_status
    from dualarm_sim.native.backend import compiled_unavailable

    status = plugin_status()
    library = f"library {status.path}" if status.loaded else f"library unavailable: {status.reason}"
    c = scenario.controller
    try:
        why_not = compiled_unavailable(controller_class(c.strategy), c.mode)
    except UnknownControllerError as err:
        return f"none ({err}); {library}"
    if c.backend == "python":
        return f'python (controller.backend = "python"); {library}'
    if why_not is None:
        return f"compiled (controller.backend = {c.backend!r}); {library}"
    if c.backend == "compiled":
        return f'unavailable: controller.backend = "compiled" refused: {why_not}'
    return f"python (auto: {why_not}); {library}"


def cmd_list(args: argparse.Namespace) -> int:
    """List the shipped scenarios with their one-line descriptions, one scenario per line."""
    rows = [("scenario", "description"), *list_scenarios()]
    width = max(len(name) for name, _ in rows)
    for name, description in rows:
        print(f"{name:<{width}}  {description}")
    return EXIT_OK


def _summary_table(summary: dict[str, Any]) -> Any:
    from rich.table import Table

    table = Table(show_header=False, box=None)
    colour = {"certified": "green", "violated": "red", "diverged": "red"}.get(
        summary["verdict"], "yellow"
    )
    table.add_row("verdict", f"[bold {colour}]{summary['verdict']}[/]")
    if "stability" in summary:
        stab = summary["stability"]
        s_colour = {"stable": "green", "unstable": "red", "diverged": "red"}.get(stab, "yellow")
        table.add_row("stability", f"[bold {s_colour}]{stab}[/]")
        table.add_row("stability_evidence", str(summary.get("stability_evidence")))
        table.add_row("preconditions_unmet", str(summary.get("preconditions_unmet") or "none"))
    keys = (
        "audited_fraction", "discrete_periods_increasing", "V_growth_rel",
        "status", "scenario", "strategy", "mode", "integrator", "timestep", "sim_time_s",
        "wall_time_s", "V0", "V_end", "max_dVdt", "first_violation_s", "audit_residual_rel_rms",
        "audit_tolerance", "V_hessian_min_eig", "converged_at_s", "final_internal_force_N",
        "final_position_error_m", "saturated_steps", "diverged_at_s", "divergence_reason",
    )  # fmt: skip
    for key in keys:
        value = summary.get(key)
        if isinstance(value, float):
            value = f"{value:.6g}"
        elif isinstance(value, dict):
            value = ", ".join(f"{k} {v:.3g}" for k, v in value.items())
        table.add_row(key, str(value))
    return table


def _make_sinks(args: argparse.Namespace, report: Any = None) -> Callable[..., Any] | None:
    from dualarm_sim.sinks import make_recorder

    def sinks(setup: Any, run_dir: Path) -> Any:
        # --no-mcap overrides record.mcap only when given; --rerun likewise (None = scenario's)
        mcap = False if args.no_mcap else None
        return make_recorder(setup, run_dir, rerun=args.rerun, mcap=mcap, report=report)

    return sinks


def cmd_run(args: argparse.Namespace) -> int:
    """Run a scenario; write summary.json, scenario.toml, model.xml (and logs) to the run dir."""
    from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

    from dualarm_sim.recording.report_data import ReportData
    from dualarm_sim.runner import run

    scenario = load_scenario(args.scenario or DEFAULT_SCENARIO, args.set)
    spawn = (args.rerun or scenario.record.rerun) == "spawn"
    if spawn:
        _need_display("--rerun spawn" if args.rerun else 'record.rerun = "spawn"')
    if args.out:
        from dualarm_sim.runner import check_run_dir

        check_run_dir(Path(args.out))  # refused before the model is built
    out = _console()
    columns = (
        TextColumn(scenario.name),
        BarColumn(),
        TextColumn("{task.completed}/{task.total} steps"),
        TimeRemainingColumn(),
    )
    with Progress(*columns, console=out, transient=True, disable=args.quiet) as bar:
        task = bar.add_task("run", total=None)

        def progress(step: int, total: int) -> None:
            bar.update(task, completed=step, total=total)

        # fed the MCAP's blocks, on its own thread: report.png without reading the file back
        report = ReportData(threaded=True)
        result = run(
            scenario,
            out_dir=Path(args.out) if args.out else None,
            sinks=_make_sinks(args, report),
            progress=progress,
        )
    assert result.run_dir is not None  # the CLI always writes its run directory
    if report.header is not None and (result.run_dir / "run.mcap").is_file():
        from dualarm_sim.recording.report import write_report

        write_report(report, result.run_dir / "report.png", summary=result.summary)
    out.print(_summary_table(result.summary))
    out.print(f"run directory: {result.run_dir}")
    return EXIT_INTERRUPTED if result.summary["status"] == "interrupted" else EXIT_OK


def _need_display(what: str) -> None:
    """Refuse (field "--rerun") a live viewer where none can open: Linux without a display."""
    if sys.platform.startswith("linux") and not (
        os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
    ):
        raise DualArmError(
            "--rerun",
            f"{what}: no display here (DISPLAY and WAYLAND_DISPLAY are unset), a viewer cannot "
            "open; use --rerun save and open run.rrd elsewhere (rerun run.rrd)",
        )


MCAP_MAGIC = b"\x89MCAP0\r\n"  # the first 8 bytes of every MCAP file (MCAP spec)


def _mcap_path(target: str) -> Path:
    """RUN_DIR or a .mcap path -> the .mcap path; one-line refusal (field "RUN") if there is
    none, or if the file is empty or not an MCAP file."""
    path = Path(target)
    if path.is_dir():
        path = path / "run.mcap"
    if not path.is_file():
        raise ScenarioError(
            "RUN", f"{target}: no run.mcap there (give a run directory or a .mcap file)"
        )
    with path.open("rb") as f:
        head = f.read(len(MCAP_MAGIC))
    if not head:
        raise DualArmError("RUN", f"{path}: empty file (the run wrote nothing to it)")
    if head != MCAP_MAGIC:
        raise DualArmError("RUN", f"{path}: not an MCAP file (no MCAP magic at its start)")
    return path


def cmd_replay(args: argparse.Namespace) -> int:
    """Rebuild a Rerun recording from a run's MCAP alone (complete or from a killed run)."""
    from dualarm_sim.native import load_plugin
    from dualarm_sim.recording.replay import replay_to_rerun

    load_plugin()  # a compiled run's model.xml names the law plugin: load it before compiling

    mcap = _mcap_path(args.run)
    if args.spawn:
        _need_display("--spawn")
    if not args.spawn and args.save is None:
        args.save = str(mcap.with_name(mcap.stem + "_replay.rrd"))
    if args.save:
        paths.refuse_bad_output_file(Path(args.save), "--save")
    result = replay_to_rerun(mcap, save=Path(args.save) if args.save else None, spawn=args.spawn)
    print(result.summary())
    if args.save:
        print(f"wrote {args.save}")
    return EXIT_OK


def cmd_report(args: argparse.Namespace) -> int:
    """Draw report.png (verdict header, V, dV/dt with the booked terms, audited residual,
    force, torque, pose errors) from the MCAP and the summary.json beside it."""
    from dualarm_sim.recording.report import make_report

    mcap = _mcap_path(args.run)
    out = Path(args.out) if args.out else mcap.with_name("report.png")
    paths.refuse_bad_output_file(out, "--out")
    print(f"wrote {make_report(mcap, out)}")
    return EXIT_OK


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="dualarm", description="MuJoCo testbed for two cooperating 6-DOF arms."
    )
    sub = parser.add_subparsers(dest="command", required=True)

    def add_scenario_args(p: argparse.ArgumentParser) -> None:
        p.add_argument(
            "scenario", nargs="?", help=f"shipped name or .toml path (default {DEFAULT_SCENARIO})"
        )
        p.add_argument(
            "--set",
            action="append",
            default=[],
            metavar="KEY.PATH=VALUE",
            help="override a scenario field, e.g. --set controller.kp=2000 (repeatable)",
        )

    p_run = sub.add_parser("run", help="run a scenario")
    add_scenario_args(p_run)
    p_run.add_argument("--out", help="run directory (default logs/<scenario>/<UTC time>/)")
    p_run.add_argument(
        "--rerun",
        choices=("save", "spawn", "off"),
        default=None,
        help="Rerun: save run.rrd, spawn a viewer, or off (default: the scenario record.rerun)",
    )
    p_run.add_argument(
        "--no-mcap", action="store_true",
        help="do not write run.mcap (default: the scenario's record.mcap)",
    )  # fmt: skip
    p_run.add_argument("--quiet", action="store_true", help="no progress bar")
    p_run.set_defaults(func=cmd_run)

    p_info = sub.add_parser("info", help="print the model's key facts")
    add_scenario_args(p_info)
    p_info.set_defaults(func=cmd_info)

    p_replay = sub.add_parser("replay", help="rebuild a Rerun recording from a run's MCAP")
    p_replay.add_argument("run", metavar="RUN_DIR|run.mcap")
    p_replay.add_argument("--save", metavar="OUT.rrd", help="write the recording here")
    p_replay.add_argument("--spawn", action="store_true", help="stream to a live Rerun viewer")
    p_replay.set_defaults(func=cmd_replay)

    p_report = sub.add_parser("report", help="draw report.png from a run's MCAP")
    p_report.add_argument("run", metavar="RUN_DIR|run.mcap")
    p_report.add_argument("--out", metavar="PNG", help="default: report.png beside the MCAP")
    p_report.set_defaults(func=cmd_report)

    p_list = sub.add_parser("list", help="list the shipped scenarios")
    p_list.set_defaults(func=cmd_list)

    from dualarm_sim.check import add_check_parser

    add_check_parser(sub)  # dualarm check: golden-record regression check (check.py)

    from dualarm_sim.linearize import add_linearize_parser

    add_linearize_parser(sub)  # dualarm linearize: closed-loop Jacobian, modes (linearize/)

    from dualarm_sim.linearize.margin_command import add_margin_parser

    add_margin_parser(sub)  # dualarm margin: stability boundary along one parameter

    from dualarm_sim.sweep import add_sweep_parser

    add_sweep_parser(sub)  # dualarm sweep: parameter grids, table, stability maps (sweep/)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except DualArmError as err:  # every refusal: one line, exit 2
        print(f"dualarm: error: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("dualarm: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except Exception as err:  # an internal error: one readable line, not a wall of text
        message = str(err).splitlines()[0][:300] if str(err) else ""
        print(f"dualarm: internal error: {type(err).__name__}: {message}", file=sys.stderr)
        if os.environ.get("DUALARM_DEBUG"):
            raise
        return EXIT_INTERNAL


if __name__ == "__main__":
    sys.exit(main())
