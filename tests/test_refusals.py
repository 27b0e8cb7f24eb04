"""Every class of bad input is a clean refusal: exit 2, one line naming the field, nothing
written (issue 13). Plus the flags that must not silently override a scenario, and a sweep
whose points fail exiting non-zero with their reasons.

Each case runs ``dualarm_sim.cli.main`` in-process from an empty directory (the default
output root ``./logs`` lies there) and compares the directory's contents before and after.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from dualarm_sim import cli
from dualarm_sim.errors import DualArmError
from dualarm_sim.scenario import MAX_STEPS, ScenarioError, load_scenario

SHORT = ("--set", "run.duration=0.05", "--quiet")
SINGULAR_OFFSET = "[0.0, -0.5, 0.5, 0.5, -0.5, 0.0]"  # see tests/test_runner.py


@pytest.fixture
def cwd(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """An empty working directory, outputs defaulting to ./logs under it."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("DUALARM_LOGS_DIR", raising=False)
    return tmp_path


def tree(root: Path) -> set[str]:
    return {str(p.relative_to(root)) for p in root.rglob("*")}


def refused(capsys: pytest.CaptureFixture[str], root: Path, *args: str) -> str:
    """Run the CLI; assert exit 2, one stderr line, nothing new under root; return the line."""
    before = tree(root)
    code = cli.main(list(args))
    out, err = capsys.readouterr()
    assert code == 2, (out, err)
    assert err.count("\n") == 1 and err.startswith("dualarm: error: "), err
    assert tree(root) == before
    return err.strip()


def test_every_refusal_is_a_dualarm_error() -> None:
    from dualarm_sim.controllers import UnknownControllerError
    from dualarm_sim.scene import SceneError
    from dualarm_sim.sweep.grid import GridError

    for cls in (ScenarioError, SceneError, UnknownControllerError, GridError):
        assert issubclass(cls, DualArmError)


def test_absurd_duration_is_refused_before_anything_is_allocated(capsys, cwd: Path) -> None:
    line = refused(capsys, cwd, "run", "--set", "run.duration=1e12")
    assert f"run.duration: must be <= {MAX_STEPS} physics steps" in line
    assert "got 1000000000000.0" in line
    # a tiny timestep is the same bound seen from the other side
    line = refused(capsys, cwd, "run", "--set", "model.timestep=1e-300")
    assert "run.duration: must be <=" in line and "model.timestep = 1e-300 s" in line


def test_absurd_rate_is_refused(capsys, cwd: Path) -> None:
    line = refused(capsys, cwd, "run", "--set", "controller.rate_hz=1e-300")
    assert line.endswith("controller.rate_hz: must be a number in [1, 1e+06] [Hz], got 1e-300")


def test_numbers_with_hundreds_of_digits_are_refused(capsys, cwd: Path) -> None:
    line = refused(capsys, cwd, "run", "--set", "model.ks=1" + "0" * 400)
    assert line.endswith(
        "model.ks: must be a number > 0 [N/m], got (an integer of more than 80 digits)"
    )
    line = refused(capsys, cwd, "run", "--set", "model.ks=1" + "0" * 5000)
    assert line.endswith("--set model.ks: a number too long to read (> 4300 digits)")
    big = cwd.parent / f"{cwd.name}-big.toml"  # a scenario file, outside the watched directory
    big.write_text("[model]\nks = 1" + "0" * 5000 + "\n")
    line = refused(capsys, cwd, "run", str(big))
    assert line.endswith("a number too long to read (> 4300 digits)")


def test_deeply_nested_arrays_are_refused(capsys, cwd: Path) -> None:
    deep = "[" * 3000 + "1" + "]" * 3000
    line = refused(capsys, cwd, "run", "--set", f"model.ks={deep}")
    assert line.endswith("--set model.ks: value nested too deeply")
    nested = "[" * 30 + "1" + "]" * 30  # readable, but shown cut in the message
    line = refused(capsys, cwd, "run", "--set", f"controller.kp={nested}")
    assert "controller.kp: must be a number >= 0 or a list of 3 such numbers" in line
    assert line.endswith("got [[[[[[[[...]]]]]]]]")
    deep_file = cwd.parent / f"{cwd.name}-deep.toml"
    deep_file.write_text(f"[model]\nks = {deep}\n")
    assert refused(capsys, cwd, "run", str(deep_file)).endswith("nested too deeply")


def test_an_out_that_is_a_file_or_under_one_is_refused(capsys, cwd: Path) -> None:
    (cwd / "afile").write_text("mine\n")
    line = refused(capsys, cwd, "run", "--out", "afile", *SHORT)
    assert line.endswith("--out afile: is a file; give a directory")
    line = refused(capsys, cwd, "run", "--out", "afile/x/y", *SHORT)
    assert line.endswith("--out afile/x/y: lies under a file (afile); give a directory")
    grid = ("--grid", "model.ks=1e3,1e4", "--set", "run.duration=0.01", "--workers", "0")
    line = refused(capsys, cwd, "sweep", "pp_hold", *grid, "--out", "afile/sweep")
    assert line.endswith("--out afile/sweep: lies under a file (afile); give a directory")
    assert (cwd / "afile").read_text() == "mine\n"


def test_output_files_are_checked_before_the_work(capsys, cwd: Path) -> None:
    """An output file that is a directory or lies under a file is refused up front (the
    linearisation or the margin search would otherwise be done and its result lost), and
    --golden must be a directory."""
    (cwd / "afile").write_text("mine\n")
    (cwd / "adir").mkdir()
    line = refused(capsys, cwd, "linearize", "pp_hold", "--json", "afile/x.json")
    assert line.endswith("--json afile/x.json: lies under a file (afile); give a file name")
    line = refused(capsys, cwd, "linearize", "pp_hold", "--json", "adir")
    assert line.endswith("--json adir: is a directory; give a file name")
    margin = ("margin", "pp_hold", "--param", "controller.kp", "--no-simulate")
    line = refused(capsys, cwd, *margin, "--json", "afile/m.json")
    assert line.endswith("--json afile/m.json: lies under a file (afile); give a file name")
    line = refused(capsys, cwd, *margin, "--plot", "adir")
    assert line.endswith("--plot adir: is a directory; give a file name")
    for update in ((), ("--update",)):
        line = refused(capsys, cwd, "check", "pp_hold", "--golden", "afile", *update)
        assert line.endswith("--golden afile: is a file; give a directory")
    assert (cwd / "afile").read_text() == "mine\n"


def test_an_empty_or_foreign_mcap_is_refused_by_replay_and_report(capsys, cwd: Path) -> None:
    (cwd / "run.mcap").write_bytes(b"")
    line = refused(capsys, cwd, "replay", ".")
    assert line.endswith("run.mcap: empty file (the run wrote nothing to it)")
    (cwd / "run.mcap").write_bytes(b"PK\x03\x04 not an mcap")
    assert refused(capsys, cwd, "report", "run.mcap").endswith(
        "not an MCAP file (no MCAP magic at its start)"
    )


def test_spawn_without_a_display_fails_fast_with_a_hint(
    capsys, cwd: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    line = refused(capsys, cwd, "run", "--rerun", "spawn", *SHORT)
    assert "--rerun spawn: no display here" in line and "use --rerun save" in line
    line = refused(capsys, cwd, "run", "--set", 'record.rerun="spawn"', *SHORT)
    assert 'record.rerun = "spawn": no display here' in line


def test_record_mcap_false_takes_effect_and_no_mcap_overrides_only_when_given(
    capsys, cwd: Path
) -> None:
    off = ("--set", "record.rerun=off")
    assert cli.main(["run", "--out", "a", "--set", "record.mcap=false", *off, *SHORT]) == 0
    assert cli.main(["run", "--out", "b", *off, *SHORT]) == 0  # record.mcap defaults to true
    assert cli.main(["run", "--out", "c", "--no-mcap", *off, *SHORT]) == 0
    capsys.readouterr()
    assert not (cwd / "a" / "run.mcap").exists() and (cwd / "a" / "summary.json").is_file()
    assert (cwd / "b" / "run.mcap").is_file()
    assert not (cwd / "c" / "run.mcap").exists()
    assert not any((cwd / d / "run.rrd").exists() for d in "abc")  # record.rerun = off holds


def test_sweep_exits_non_zero_when_points_fail_and_prints_why(capsys, cwd: Path) -> None:
    grid = f"initial.leader_qpos_offset=[0,0,0,0,0,0],{SINGULAR_OFFSET}"
    args = ["sweep", "pp_hold", "--grid", grid, "--set", "run.duration=0.05"]
    code = cli.main([*args, "--workers", "0", "--no-maps", "--quiet", "--out", "sw"])
    out, _ = capsys.readouterr()
    assert code == 1
    lines = [line for line in out.splitlines() if line.startswith("failed: point 1 ")]
    assert len(lines) == 1 and "error: " in lines[0], out
    assert "the start is singular for the leader" in lines[0]
    assert "dualarm sweep: 1 of 2 points failed" in out


def test_api_refuses_before_writing(cwd: Path) -> None:
    import dualarm_sim

    with pytest.raises(ScenarioError, match=r"run\.duration: must be <="):
        dualarm_sim.run("pp_hold", ["run.duration=1e12"], sinks=("mcap",))
    with pytest.raises(DualArmError, match="sinks: unknown"):
        dualarm_sim.run("pp_hold", sinks=("csv",))
    assert tree(cwd) == set()
    assert load_scenario("pp_hold").record.mcap  # the shipped default the CLI must not override


def test_spawning_a_viewer_leaves_the_users_rerun_settings_alone(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """RerunSink(mode="spawn") starts the viewer and nothing else: no `rerun analytics ...`
    (or any other) command that would rewrite the user's Rerun config."""
    import subprocess

    import rerun as rr

    from dualarm_sim.build import setup_run
    from dualarm_sim.recording.rerun_sink import RerunSink
    from dualarm_sim.sinks import run_header

    commands: list[object] = []
    monkeypatch.setattr(subprocess, "run", lambda *a, **k: commands.append(a))
    monkeypatch.setattr(subprocess, "Popen", lambda *a, **k: commands.append(a))
    spawned: list[dict] = []
    monkeypatch.setattr(rr, "spawn", lambda **kw: spawned.append(kw))
    sink = RerunSink(mode="spawn")
    sink.open(run_header(setup_run(load_scenario("pp_hold", ["run.duration=0.01"]))))
    sink.close("completed")
    assert len(spawned) == 1 and commands == []
