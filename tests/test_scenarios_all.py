"""Every file in dualarm_sim/scenarios/: loads, runs (shortened), is deterministic, stays
finite and writes every output file (summary.json, scenario.toml, model.xml, and run.mcap
when recording).

Runs are shortened to just past the scenario's last scheduled step (target or force step), at
least SHORT_S, so every part of the scenario's schedule is exercised.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from dualarm_sim.paths import SCENARIOS_DIR
from dualarm_sim.recording import read_run
from dualarm_sim.runner import run
from dualarm_sim.scenario import Scenario, load_scenario, scenario_to_dict
from dualarm_sim.sinks import make_recorder

FILES = sorted(p for p in SCENARIOS_DIR.iterdir() if p.is_file())
SHORT_S = 0.25  # [s] shortest run
PAST_LAST_STEP_S = 0.1  # [s] run on past the last scheduled step


def shortened(path: Path) -> Scenario:
    full = load_scenario(path)
    times = [s.t for s in full.targets.steps] + [s.t for s in full.controller.force_steps]
    duration = min(full.run.duration, max(SHORT_S, max(times, default=0.0) + PAST_LAST_STEP_S))
    return load_scenario(path, [f"run.duration={duration!r}"])


def comparable(summary: dict[str, Any]) -> str:
    """The summary without wall-clock time, as canonical JSON (NaN-safe equality)."""
    return json.dumps({k: v for k, v in summary.items() if k != "wall_time_s"}, sort_keys=True)


def finite_numbers(value: Any, path: str = "summary") -> list[str]:
    """Paths of every non-finite number inside a summary value."""
    if isinstance(value, dict):
        return [p for k, v in value.items() for p in finite_numbers(v, f"{path}.{k}")]
    if isinstance(value, list):
        return [p for i, v in enumerate(value) for p in finite_numbers(v, f"{path}[{i}]")]
    if isinstance(value, float) and not math.isfinite(value):
        return [path]
    return []


def test_scenarios_dir_holds_only_scenarios() -> None:
    assert FILES, f"no scenario files in {SCENARIOS_DIR}"
    assert [p.name for p in FILES if p.suffix != ".toml"] == []


@pytest.mark.parametrize("path", FILES, ids=[p.stem for p in FILES])
def test_scenario_runs_deterministic_finite_and_writes_outputs(path: Path, tmp_path: Path) -> None:
    scenario = shortened(path)
    first = run(scenario, out_dir=tmp_path / "a", keep_series=True)
    second = run(scenario, out_dir=tmp_path / "b")
    s = first.summary

    # Runs to its (shortened) end and stays finite: summary and every monitor series.
    assert s["status"] == "completed", s.get("divergence_reason")
    assert s["steps"] == round(scenario.run.duration / scenario.model.timestep)
    assert finite_numbers(s) == []
    series = first.monitor.series()
    bad = [name for name, v in series.fields.items() if not np.all(np.isfinite(v))]
    assert bad == [], f"non-finite monitor series: {bad}"
    assert np.all(np.isfinite(first.setup.data.qpos)) and np.all(np.isfinite(first.setup.data.qvel))

    # Deterministic: the same summary twice (wall-clock time excluded).
    assert comparable(second.summary) == comparable(s)

    # Every output file, with the content it should have.
    for d, result in ((tmp_path / "a", first), (tmp_path / "b", second)):
        written = json.loads((d / "summary.json").read_text())
        assert json.dumps(written, sort_keys=True) == json.dumps(result.summary, sort_keys=True)
        assert "<mujoco" in (d / "model.xml").read_text()
        resolved = load_scenario(d / "scenario.toml")
        assert scenario_to_dict(resolved) == scenario_to_dict(scenario)

    # Recording: run.mcap written (Rerun off), readable, one row per state, same summary.
    rec_dir = tmp_path / "rec"
    recorded = run(
        scenario, out_dir=rec_dir, sinks=lambda setup, d: make_recorder(setup, d, rerun="off")
    )
    assert comparable(recorded.summary) == comparable(s), "recording changed the run"
    for name in ("summary.json", "scenario.toml", "model.xml", "run.mcap"):
        assert (rec_dir / name).is_file() and (rec_dir / name).stat().st_size > 0, name
    assert not (rec_dir / "run.rrd").exists()
    mcap = read_run(rec_dir / "run.mcap")
    assert not mcap.recovered
    assert mcap.n_steps == s["steps"] + 1
    assert np.all(np.isfinite(mcap.topics["/monitor"]))
