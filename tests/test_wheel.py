"""The package as a user installs it: build the wheel, list it, install it into a fresh
virtual environment and use it from an empty directory (issue 13).

Cheap by construction: the wheel is built once per session without build isolation (no
download), the fresh environment is made without pip and sees this interpreter's installed
dependencies through a ``.pth`` line (the dependencies are not installed again; the source
tree's own editable install is not processed there, so `dualarm_sim` comes from the wheel),
and the wheel is installed with ``--no-deps``. Whether or not the build compiles a C
extension, the wheel must hold the same package data and behave the same.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import sysconfig
import venv
import zipfile
from pathlib import Path

import pytest

from dualarm_sim.paths import GOLDEN_DIR, MODELS_DIR, SCENARIOS_DIR

ROOT = Path(__file__).resolve().parent.parent


def _run(argv: list[str | Path], cwd: Path, **env: str) -> subprocess.CompletedProcess[str]:
    environ = {k: v for k, v in os.environ.items() if k not in ("DUALARM_LOGS_DIR", "PYTHONPATH")}
    return subprocess.run(
        [str(a) for a in argv],
        cwd=cwd,
        env={**environ, "MPLBACKEND": "Agg", **env},
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )


@pytest.fixture(scope="session")
def wheel(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("wheel")
    # Built from a clean copy of the tree: build/ and *.egg-info stay out of the source tree,
    # and only what the tree declares (no stale build products, no outputs) can get in.
    src = tmp_path_factory.mktemp("src") / "dualarm-sim"
    junk = (".*", "build", "dist", "*.egg-info", "logs", "__pycache__", "*.so", "*.pyd")
    shutil.copytree(ROOT, src, ignore=shutil.ignore_patterns(*junk))
    cmd = [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q"]
    done = _run([*cmd, "-w", out, src], cwd=src)
    assert done.returncode == 0, done.stderr
    (path,) = out.glob("dualarm_sim-*.whl")
    return path


@pytest.fixture(scope="session")
def installed(wheel: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A fresh venv with the wheel installed; returns its bin/ directory."""
    root = tmp_path_factory.mktemp("venv")
    venv.create(root, with_pip=False)
    python = root / "bin" / "python"
    purelib = _run(
        [python, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], cwd=root
    ).stdout.strip()
    # this interpreter's dependencies, appended after the new venv's own site-packages
    ours = dict.fromkeys([sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]])
    Path(purelib, "zz_test_dependencies.pth").write_text("\n".join(ours) + "\n")
    pip = [sys.executable, "-m", "pip", "--python", python, "install", "-q"]
    done = _run([*pip, "--no-deps", "--no-build-isolation", wheel], cwd=root)
    assert done.returncode == 0, done.stderr
    return root / "bin"


def test_the_wheel_holds_models_scenarios_golden_records_and_py_typed(wheel: Path) -> None:
    names = set(zipfile.ZipFile(wheel).namelist())
    for src, sub in ((MODELS_DIR, "models"), (SCENARIOS_DIR, "scenarios"), (GOLDEN_DIR, "golden")):
        shipped = sorted(p.name for p in src.iterdir() if p.suffix in (".xml", ".toml"))
        assert shipped, src
        missing = [n for n in shipped if f"dualarm_sim/{sub}/{n}" not in names]
        assert not missing, (sub, missing)
    assert "dualarm_sim/py.typed" in names
    assert not [n for n in names if n.startswith(("tests/", "logs/", "benchmarks/"))]


def test_installed_wheel_lists_runs_and_checks_from_an_empty_directory(
    installed: Path, tmp_path: Path
) -> None:
    work = tmp_path / "empty"
    work.mkdir()
    where = _run(
        [installed / "python", "-c", "import dualarm_sim; print(dualarm_sim.__file__)"], cwd=work
    )
    package = Path(where.stdout.strip()).parent
    assert package.is_relative_to(installed.parent), where  # the wheel's copy, not the tree

    listed = _run([installed / "dualarm", "list"], cwd=work)
    assert listed.returncode == 0, listed.stderr
    names = {line.split()[0] for line in listed.stdout.splitlines()[1:]}
    assert names == {p.stem for p in SCENARIOS_DIR.glob("*.toml")}

    ran = _run([installed / "dualarm", "run", "pp_hold", "--set", "run.duration=0.2"], cwd=work)
    assert ran.returncode == 0, ran.stderr
    (run_dir,) = (work / "logs" / "pp_hold").iterdir()
    files = {"summary.json", "scenario.toml", "model.xml", "run.mcap", "run.rrd", "report.png"}
    assert files <= {p.name for p in run_dir.iterdir()}
    summary = json.loads((run_dir / "summary.json").read_text())
    assert (summary["verdict"], summary["steps"]) == ("certified", 200)
    assert f"run directory: {run_dir.relative_to(work)}" in ran.stdout or str(run_dir) in ran.stdout

    logs = tmp_path / "elsewhere"
    ran = _run(
        [installed / "dualarm", "run", "--set", "run.duration=0.05", "--rerun", "off"],
        cwd=work,
        DUALARM_LOGS_DIR=str(logs),
    )
    assert ran.returncode == 0, ran.stderr
    assert len(list((logs / "pp_hold").iterdir())) == 1

    checked = _run([installed / "dualarm", "check", "pp_hold"], cwd=work)
    assert checked.returncode == 0, checked.stdout + checked.stderr
    assert "dualarm check: passed" in checked.stdout
    assert {p.name for p in work.iterdir()} == {"logs"}  # check wrote nothing
    assert not (package / "logs").exists() and not (package.parent / "logs").exists()
