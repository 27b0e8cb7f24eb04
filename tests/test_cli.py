"""The ``dualarm`` command: list, info, run, and its exit statuses (0 / 2 / 130).

Most cases call ``dualarm_sim.cli.main`` in-process (fast, stderr captured); a few run the
installed console script in a subprocess to check the real entry point: no traceback, exit
status, files."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from importlib.metadata import entry_points
from pathlib import Path

import mujoco
import pytest

import dualarm_sim
from dualarm_sim import cli, paths, runner
from dualarm_sim.controllers import ENTRY_POINT_GROUP
from dualarm_sim.scenario import list_scenarios

DUALARM = Path(sys.executable).with_name("dualarm")
REGISTERED = ", ".join(sorted(ep.name for ep in entry_points(group=ENTRY_POINT_GROUP)))
SINGULAR_OFFSET = "[0.0, -0.5, 0.5, 0.5, -0.5, 0.0]"  # see tests/test_runner.py
SUMMARY_FIELDS = {
    "scenario": str,
    "strategy": str,
    "mode": str,
    "integrator": str,
    "timestep": float,
    "steps": int,
    "sim_time_s": float,
    "wall_time_s": float,
    "status": str,
    "diverged_at_s": type(None),
    "final_sensor_force_N": list,
    "final_sensor_torque_Nm": list,
    "final_position_error_m": dict,
    "saturated_steps": int,
    "stability": str,
    "stability_evidence": str,
    "audited_fraction": float,
    "preconditions": dict,
    "dualarm_sim_version": str,
    "mujoco_version": str,
}


def dualarm(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [str(DUALARM), *args], capture_output=True, text=True, timeout=120, check=False
    )


def main(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str, str]:
    code = cli.main(list(args))
    out, err = capsys.readouterr()
    return code, out, err


# ---------------------------------------------------------------------------- list, info
def test_list_prints_every_shipped_scenario_with_its_description() -> None:
    proc = dualarm("list")  # piped: one scenario per line, never wrapped
    assert proc.returncode == 0 and proc.stderr == ""
    lines = proc.stdout.splitlines()
    shipped = list_scenarios()
    assert len(shipped) >= 7
    for name, description in shipped:
        (line,) = [ln for ln in lines if ln.split()[:1] == [name]]
        assert line.split(None, 1)[1] == description


def test_info_prints_the_model_facts(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, err = main(capsys, "info", "pp_squeeze", "--set", "model.ks=20000")
    assert code == 0 and err == ""
    assert "scenario pp_squeeze" in out and f"MuJoCo {mujoco.__version__}" in out
    assert re.search(r"\bnv = 12\b", out)
    assert "ks = 20000 N/m" in out and "kr = 50 N m/rad" in out
    masses = [float(m) for m in re.findall(r"moving mass ([\d.]+) kg", out)]
    sigmas = [float(s) for s in re.findall(r"sigma_min\(J\) = ([\d.]+)", out)]
    assert len(masses) == 2 and len(sigmas) == 2
    # the leader carries the 2 kg load rigidly, the follower holds it through the spring
    assert masses[0] - masses[1] == pytest.approx(2.0, abs=1e-3)
    assert "2 kg bar" in out
    assert sigmas == [pytest.approx(0.139, abs=1e-3)] * 2  # MUJOCO_NOTES' home: 0.139


# ---------------------------------------------------------------------------------- run
def test_run_writes_summary_with_the_documented_fields(tmp_path: Path) -> None:
    out = tmp_path / "run"
    proc = dualarm(
        "run", "pp_hold", "--set", "run.duration=0.2", "--out", str(out), "--rerun", "off"
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr == ""
    assert f"run directory: {out}" in proc.stdout
    assert {"summary.json", "scenario.toml", "model.xml", "run.mcap"} <= {
        p.name for p in out.iterdir()
    }
    assert not (out / "run.rrd").exists()  # --rerun off
    summary = json.loads((out / "summary.json").read_text())
    for key, kind in SUMMARY_FIELDS.items():
        assert isinstance(summary[key], kind), (key, summary.get(key))
    assert (summary["scenario"], summary["strategy"], summary["mode"]) == (
        "pp_hold", "pp", "continuous",
    )  # fmt: skip
    assert (summary["integrator"], summary["timestep"]) == ("RK4", 0.001)
    assert summary["steps"] == 200 and summary["sim_time_s"] == pytest.approx(0.2)
    assert summary["status"] == "completed" and summary["diverged_at_s"] is None
    assert len(summary["final_sensor_force_N"]) == 3
    assert len(summary["final_sensor_torque_Nm"]) == 3
    assert all(isinstance(x, float) for x in summary["final_sensor_force_N"])
    assert set(summary["final_position_error_m"]) == {"leader", "follower"}
    assert all(0 <= v < 0.05 for v in summary["final_position_error_m"].values())
    assert summary["saturated_steps"] == 0
    assert summary["dualarm_sim_version"] == dualarm_sim.__version__
    assert summary["mujoco_version"] == mujoco.__version__


# ----------------------------------------------------------------------------- refusals
# (--set arguments, the field named, how the one-line message starts after "dualarm: error: ")
REFUSALS = [
    pytest.param(
        ("--set", "model.kss=1"),
        "model.kss",
        "unknown key model.kss (allowed keys in [model]: ks, kr,",
        id="unknown-key",
    ),
    pytest.param(
        ("--set", "model.ks=stiff"),
        "model.ks",
        'model.ks: must be a number > 0 [N/m], got "stiff"',
        id="wrong-type",
    ),
    pytest.param(
        ("--set", "controller.kp=true"),
        "controller.kp",
        "controller.kp: must be a number",
        id="wrong-type-bool",
    ),
    pytest.param(
        ("--set", "model.ks=-1e4"),
        "model.ks",
        "model.ks: must be a number > 0 [N/m], got -10000.0",
        id="negative-stiffness",
    ),
    pytest.param(
        ("--set", "model.timestep=0"),
        "model.timestep",
        "model.timestep: must be a number in (0, 0.01] [s], got 0",
        id="dt-zero",
    ),
    pytest.param(
        ("--set", "model.timestep=-1e-3"),
        "model.timestep",
        "model.timestep: must be a number in (0, 0.01] [s], got -0.001",
        id="dt-negative",
    ),
    pytest.param(
        ("--set", "targets.steps=[{t = 0.1, offset = [0.3, 0.0, 0.0]}]"),
        "targets.steps",
        "targets.steps: the follower target at t = 0.1 s, p = [0.95, 0.0, 0.4] m, cannot be "
        "reached",
        id="unreachable-target",
    ),
    pytest.param(
        ("--set", f"initial.follower_qpos_offset={SINGULAR_OFFSET}"),
        "initial.follower_qpos_offset",
        "initial.follower_qpos_offset: the start is singular for the follower (smallest "
        "singular value of J",
        id="singular-start",
    ),
    pytest.param(
        ("--set", "controller.delay_ms=2"),
        "controller.delay_ms",
        'controller.delay_ms: must be 0 [ms] unless controller.mode = "sampled", got 2.0',
        id="delay-in-continuous",
    ),
    pytest.param(
        ("--set", 'controller.mode="sampled"', "--set", "controller.rate_hz=300"),
        "controller.rate_hz",
        "controller.rate_hz: must make the control period 1/rate_hz an integer multiple of "
        "model.timestep = 0.001 s, got 300 Hz",
        id="rate-not-multiple",
    ),
    pytest.param(
        ("--set", 'controller.strategy="nope"'),
        "controller.strategy",
        f"controller.strategy: unknown controller 'nope'; registered: {REGISTERED}",
        id="unknown-strategy",
    ),
    pytest.param(
        ("--set", "model"),
        "--set",
        '--set "model": malformed override, expected table.key=value',
        id="malformed-set",
    ),
]


@pytest.mark.parametrize(("args", "field", "text"), REFUSALS)
def test_bad_input_exits_2_with_one_line_and_writes_nothing(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, args, field: str, text: str
) -> None:
    out = tmp_path / "run"
    code, _, err = main(capsys, "run", "pp_hold", *args, "--out", str(out), "--quiet")
    assert code == 2
    assert err.count("\n") == 1 and err.endswith("\n"), err
    assert err.startswith(f"dualarm: error: {text}"), err
    assert field in err and "Traceback" not in err
    assert not out.exists()


def test_bad_input_writes_no_default_run_directory(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv(paths.LOGS_ENV, str(tmp_path / "logs"))
    code, _, err = main(capsys, "run", "pp_hold", "--set", 'controller.strategy="nope"', "--quiet")
    assert code == 2 and err.startswith("dualarm: error: controller.strategy: unknown controller")
    assert not (tmp_path / "logs").exists()


def test_bad_input_through_the_console_script(tmp_path: Path) -> None:
    out = tmp_path / "run"
    proc = dualarm("run", "pp_hold", "--set", "model.ks=-1", "--out", str(out))
    assert proc.returncode == 2
    assert proc.stderr == ("dualarm: error: model.ks: must be a number > 0 [N/m], got -1\n")
    assert not out.exists()


def test_unknown_scenario_and_info_refusals(capsys: pytest.CaptureFixture[str]) -> None:
    code, _, err = main(capsys, "run", "no_such_scenario", "--quiet")
    assert code == 2 and err.startswith('dualarm: error: unknown scenario "no_such_scenario"')
    assert "pp_hold" in err and err.count("\n") == 1
    code, _, err = main(capsys, "info", "--set", "model.kr=-1")
    assert code == 2 and err.startswith("dualarm: error: model.kr: must be a number >= 0")


def test_existing_run_directory_is_refused(capsys: pytest.CaptureFixture[str], tmp_path: Path):
    out = tmp_path / "run"
    args = ("run", "pp_hold", "--set", "run.duration=0.02", "--out", str(out), "--quiet")
    code, _, err = main(capsys, *args, "--no-mcap", "--rerun", "off")
    assert code == 0 and err == ""
    before = (out / "summary.json").read_bytes()
    code, _, err = main(capsys, *args, "--rerun", "off")
    assert code == 2 and err.startswith(f"dualarm: error: --out {out}: already holds a run")
    assert (out / "summary.json").read_bytes() == before and not (out / "run.mcap").exists()


# ------------------------------------------------------------ divergence and Ctrl-C
def test_divergence_exits_0_and_writes_every_file(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    out = tmp_path / "run"
    code, stdout, err = main(
        capsys, "run", "pp_hold", "--set", "run.duration=1", "--set",
        "testing.joint_power_injection=50", "--out", str(out), "--rerun", "off", "--quiet",
    )  # fmt: skip
    assert code == 0 and err == ""
    for name in ("summary.json", "scenario.toml", "model.xml", "run.mcap"):
        assert (out / name).is_file(), name
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "diverged" and summary["verdict"] == "diverged"
    assert 0 < summary["diverged_at_s"] < 1
    assert "diverged" in stdout


def test_ctrl_c_exits_130_and_writes_every_file(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A KeyboardInterrupt in the middle of the run (raised from the progress report, between
    two steps, once) -> status "interrupted", files written, exit status 130."""
    real_run = runner.run

    def run_with_ctrl_c(scenario, *, out_dir=None, sinks=None, progress=None):
        fired: list[int] = []

        def report(step: int, total: int) -> None:
            progress(step, total)
            if step >= 100 and not fired:
                fired.append(step)
                raise KeyboardInterrupt

        return real_run(scenario, out_dir=out_dir, sinks=sinks, progress=report)

    monkeypatch.setattr(runner, "run", run_with_ctrl_c)
    out = tmp_path / "run"
    code, _, err = main(
        capsys, "run", "pp_hold", "--set", "run.duration=0.5", "--out", str(out), "--rerun", "off"
    )
    assert code == 130 and err == ""
    for name in ("summary.json", "scenario.toml", "model.xml", "run.mcap"):
        assert (out / name).is_file(), name
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "interrupted" and summary["steps"] == 100
    assert mujoco.get_mjcb_control() is None


def test_ctrl_c_before_the_run_exits_130(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(runner, "run", interrupted)
    code, _, err = main(capsys, "run", "pp_hold", "--out", str(tmp_path / "run"), "--quiet")
    assert code == 130 and err == "dualarm: interrupted\n"
