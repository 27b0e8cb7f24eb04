"""Sweeps on rollout threads (sweep/rollout.py) against the same points run one by one with
`runner.run`: bit-identical summaries and tables (compared as JSON / table text, so NaN and
float reprs compare exactly; wall_time_s is left out: it is a timing)."""

from __future__ import annotations

import json
import tempfile
from pathlib import Path

import pytest

from dualarm_sim.runner import run
from dualarm_sim.scenario import load_scenario
from dualarm_sim.sweep import SweepSpec, plan_sweep, read_table, rollout, run_sweep

COMPILED = "controller.backend=compiled"


def _text(summary: dict) -> str:
    return json.dumps({k: v for k, v in summary.items() if k != "wall_time_s"})


def test_rollout_summaries_equal_runs_one_by_one(monkeypatch: pytest.MonkeyPatch) -> None:
    """Three gains (one model each, one rollout, 2 threads), PF on implicitfast and a diverging
    point, rolled out; a sampled point with delay (its logged held sample, /control's
    sensor_wrench_seen, is the runner's) and a point with a setpoint step are not rollable
    and run by the runner; all equal runs one by one."""
    scenarios = [
        load_scenario("pp_hold", [COMPILED, "run.duration=0.3", f"controller.kp={kp}"])
        for kp in (500.0, 1000.0, 2000.0)
    ]
    scenarios += [
        load_scenario("sampled_delay", [COMPILED, "run.duration=0.1"]),
        load_scenario("pf_hold", [COMPILED, "run.duration=0.2", 'model.integrator="implicitfast"']),
        load_scenario(
            "pp_hold", [COMPILED, "run.duration=1.0", "testing.joint_power_injection=50"]
        ),
        load_scenario("pp_step", [COMPILED, "run.duration=1.02"]),
    ]
    by_runner: list[str] = []
    real = rollout._by_runner
    monkeypatch.setattr(rollout, "_by_runner", lambda s: (by_runner.append(s.name), real(s))[1])
    got = rollout.roll_out(scenarios, nthread=2)
    assert by_runner == ["sampled_delay", "pp_step"]  # the rest, diverging one too, rolled out
    assert got[5]["status"] == "diverged" and got[0]["status"] == "completed"
    with tempfile.TemporaryDirectory() as tmp:
        for i, (s, g) in enumerate(zip(scenarios, got, strict=True)):
            expected = run(s, out_dir=Path(tmp) / str(i)).summary
            assert _text(g) == _text(expected), s.name
    assert _text(got[0]) != _text(got[1])  # the gains matter


def _rows(sweep_dir: Path) -> list[dict[str, str]]:
    _, rows = read_table(sweep_dir)
    return sorted(
        ({k: v for k, v in r.items() if k != "wall_time_s"} for r in rows),
        key=lambda r: int(r["point_id"]),
    )


def test_sweep_on_rollout_threads_equals_one_run_per_point(tmp_path: Path) -> None:
    plan = plan_sweep(
        SweepSpec(
            "pp_hold", grids=("controller.kv=80:120:lin3",), sets=(COMPILED, "run.duration=0.2")
        )
    )
    a = run_sweep(plan, tmp_path / "rollout", workers=0, rollout_threads=2)
    b = run_sweep(plan, tmp_path / "runner", workers=0, rollout_threads=0)
    assert a.complete and b.complete
    assert a.n_steps_new == b.n_steps_new == 3 * 200  # 3 points x 0.2 s at 1 ms
    assert _rows(tmp_path / "rollout") == _rows(tmp_path / "runner")
