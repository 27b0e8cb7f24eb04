"""The public Python API at the package root: `dualarm_sim.run` returns summary, series and
verdict in memory and writes nothing unless sinks are asked for; `Controller` is abstract."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import dualarm_sim
from dualarm_sim.controllers.base import Controller
from dualarm_sim.scenario import load_scenario

SHORT = ["run.duration=0.1"]


def files_under(root: Path) -> set[Path]:
    return set(root.rglob("*"))


def test_run_in_memory_writes_nothing_and_returns_everything(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("DUALARM_LOGS_DIR", str(tmp_path / "logs"))
    result = dualarm_sim.run("pp_hold", SHORT)
    assert files_under(tmp_path) == set() and result.run_dir is None
    assert result.summary["steps"] == 100 and result.summary["verdict"] == result.verdict.verdict
    V = result.series.fields["V"]
    assert V.shape == (101,) and np.all(np.isfinite(V))  # one value per state, steps + 1
    assert result.summary["V0"] == pytest.approx(float(V[0]), rel=0, abs=0)


def test_overrides_as_a_mapping_equal_the_strings() -> None:
    a = dualarm_sim.run("pp_hold", {"run.duration": 0.05, "controller.kp": [900, 900, 900]})
    b = dualarm_sim.run("pp_hold", ["run.duration=0.05", "controller.kp=[900,900,900]"])
    c = dualarm_sim.run(load_scenario("pp_hold"), ["run.duration=0.05", "controller.kp=900"])
    for r in (b, c):  # deterministic: bit-identical series
        assert np.array_equal(a.series.fields["V"], r.series.fields["V"])
    assert a.setup.scenario.controller.kp == (900.0, 900.0, 900.0)


def test_sinks_write_the_run_directory_as_the_cli_does(tmp_path: Path) -> None:
    out = tmp_path / "run"
    result = dualarm_sim.run("pp_hold", SHORT, sinks=("mcap",), out_dir=out)
    assert result.run_dir == out
    assert {p.name for p in out.iterdir()} == {
        "summary.json",
        "scenario.toml",
        "model.xml",
        "run.mcap",
    }
    on_disk = json.loads((out / "summary.json").read_text())
    assert on_disk["V_end"] == result.summary["V_end"]
    only = dualarm_sim.run("pp_hold", SHORT, sinks="files", out_dir=tmp_path / "files")
    assert only.run_dir is not None
    assert {p.name for p in only.run_dir.iterdir()} == {
        "summary.json",
        "scenario.toml",
        "model.xml",
    }


def test_controller_is_an_abstract_base_class() -> None:
    class NoLaw(Controller):
        name = "nolaw"

    with pytest.raises(TypeError, match="abstract"):
        NoLaw(None, None, None)  # type: ignore[arg-type]


def test_the_package_is_typed() -> None:
    assert (Path(dualarm_sim.__file__).parent / "py.typed").is_file()
    assert set(dualarm_sim.__all__) >= {"run", "DualArmError", "ScenarioError", "load_scenario"}


def test_keep_series_is_refused_past_its_bound_before_anything_runs(tmp_path) -> None:
    """A whole series is ~1 kB per step in memory: past api.KEEP_SERIES_MAX_STEPS the API
    refuses keep_series=True (one line, naming the fix), before anything runs."""
    from dualarm_sim.api import KEEP_SERIES_MAX_STEPS

    duration = (KEEP_SERIES_MAX_STEPS + 1) * 1e-3
    with pytest.raises(dualarm_sim.DualArmError, match="pass keep_series=False") as info:
        dualarm_sim.run("pp_hold", [f"run.duration={duration}"])
    assert info.value.field == "keep_series" and "\n" not in str(info.value)
