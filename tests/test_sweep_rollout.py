"""Sweeps on rollout threads (sweep/rollout.py) against the same points run one by one with
`runner.run`: bit-identical summaries and tables (compared as JSON / table text, so NaN and
float reprs compare exactly; wall_time_s is left out: it is a timing)."""

from __future__ import annotations

import json
import tempfile
from pathlib import Path

import mujoco
import numpy as np
import pytest

from dualarm_sim.paths import MODELS_DIR
from dualarm_sim.runner import run
from dualarm_sim.scenario import load_scenario
from dualarm_sim.sweep import SweepSpec, plan_sweep, read_table, rollout, run_sweep

COMPILED = "controller.backend=compiled"


def _text(summary: dict) -> str:
    return json.dumps({k: v for k, v in summary.items() if k != "wall_time_s"})


def _limited_arm(tmp: Path) -> Path:
    """The UR5e with wrist 3 limited to [1.45, 1.6] rad (home 1.5708), as in
    tests/test_joint_constraints.py."""
    text = (MODELS_DIR / "ur5e.xml").read_text()
    old = '<joint name="wrist_3" class="size1"/>'
    assert old in text
    arm = tmp / "limited.xml"
    arm.write_text(text.replace(old, '<joint name="wrist_3" class="size1" range="1.45 1.6"/>'))
    return arm


def _at_the_limit(tmp: Path, *overrides: str):
    """pp_hold whose follower's wrist 3 is driven into its limit within 0.6 s."""
    follower = f"model.follower_arm={_limited_arm(tmp)}"
    spin = "initial.follower_qvel=[0,0,0,0,0,4]"
    return load_scenario("pp_hold", [COMPILED, follower, "run.duration=0.6", spin, *overrides])


def _compare(scenarios: list, monkeypatch: pytest.MonkeyPatch, expect_runner: list[str]) -> list:
    """Roll the scenarios out on 2 threads; each summary must equal runner.run's (all keys but
    wall_time_s, as JSON text: exact, NaN included). Returns the rolled-out summaries."""
    by_runner: list[str] = []
    real = rollout._by_runner
    monkeypatch.setattr(rollout, "_by_runner", lambda s: (by_runner.append(s.name), real(s))[1])
    got = rollout.roll_out(scenarios, nthread=2)
    assert by_runner == expect_runner
    with tempfile.TemporaryDirectory() as tmp:
        for i, (s, g) in enumerate(zip(scenarios, got, strict=True)):
            expected = run(s, out_dir=Path(tmp) / str(i)).summary
            assert _text(g) == _text(expected), s.name
    return got


def test_rollout_summaries_equal_runs_one_by_one(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    """Three gains (one model each, one batch, 2 threads), PF on implicitfast, a diverging
    point and a follower that runs into a joint limit (constraint rows across a chunk end:
    the warm start persists) are rolled out; a point with joint friction is not (its rows
    carry no constraint force) and runs by the runner; all equal runs one by one."""
    scenarios = [
        load_scenario("pp_hold", [COMPILED, "run.duration=0.3", f"controller.kp={kp}"])
        for kp in (500.0, 1000.0, 2000.0)
    ]
    scenarios += [
        load_scenario("pf_hold", [COMPILED, "run.duration=0.2", 'model.integrator="implicitfast"']),
        load_scenario(
            "pp_hold", [COMPILED, "run.duration=1.0", "testing.joint_power_injection=50"]
        ),
        _at_the_limit(tmp_path),
        load_scenario("pp_hold", [COMPILED, "run.duration=0.1", "model.joint_frictionloss=0.2"]),
    ]
    got = _compare(scenarios, monkeypatch, expect_runner=["pp_hold"])
    assert got[4]["status"] == "diverged" and got[0]["status"] == "completed"
    assert _text(got[0]) != _text(got[1])  # the gains matter


def test_rollout_of_setpoint_steps_equals_runs_one_by_one(monkeypatch: pytest.MonkeyPatch) -> None:
    """Setpoint schedules: a pose step at 1 s (PP) and a force step at 1.5 s (PF) with a pose
    step at 1 s, rolled out in chunks split at each segment start, where the new setpoint is
    written into the plugin state; equal runs one by one, the jumps booked."""
    scenarios = [
        load_scenario("pp_step", [COMPILED, "run.duration=1.02"]),
        load_scenario("pf_force_step", [COMPILED, "run.duration=1.52"]),
    ]
    got = _compare(scenarios, monkeypatch, expect_runner=[])
    assert [len(g["setpoint_jumps"]) for g in got] == [1, 1]


def test_rollout_of_a_load_path_equals_runs_one_by_one(monkeypatch: pytest.MonkeyPatch) -> None:
    """A load path (the plugin carries the setpoint along it): the tracking figures fed block
    by block from the rolled-out rows equal the runner's; the targets move from 1 s on."""
    scenarios = [load_scenario("pp_transport", [COMPILED, "run.duration=1.1"])]
    got = _compare(scenarios, monkeypatch, expect_runner=[])
    assert got[0]["tracking"]["path_error_peak_m"] is not None


def test_rollout_of_sampled_points_equals_runs_one_by_one(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    """Sampled mode (the digital controller's hold, delay queue and sensor chain live in the
    plugin state): a delayed 500 Hz controller over more than one hand-over, a noisy filtered
    late sensor, and a sampled follower at a joint limit (its constraint force takes the held
    torque from the live plugin state at each hand-over, as the runner's does)."""
    scenarios = [
        load_scenario("sampled_delay", [COMPILED, "run.duration=0.3"]),
        load_scenario("realistic_sensor", [COMPILED, "run.duration=0.1"]),
        _at_the_limit(tmp_path, 'controller.mode="sampled"'),
    ]
    got = _compare(scenarios, monkeypatch, expect_runner=[])
    assert all(g["mode"] == "sampled" for g in got)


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


def test_linearisation_of_a_rolled_out_setup_equals_a_fresh_one() -> None:
    """The sweep linearises each rolled-out point on its own setup (sweep/execute.py: no second
    build): after the batch moved its controller's setpoint and wrote its plugin state, the
    matrix and spectral radius equal a fresh linearisation's, bit for bit (continuous with a
    setpoint step, and sampled with delay)."""
    from dualarm_sim.build import setup_run
    from dualarm_sim.linearize import linearize

    scenarios = [
        load_scenario("pp_step", [COMPILED, "run.duration=1.01"]),
        load_scenario("sampled_delay", [COMPILED, "run.duration=0.05"]),
    ]
    setups = [setup_run(s) for s in scenarios]
    rollout.roll_out_setups(setups, nthread=2)
    for s, setup in zip(scenarios, setups, strict=True):
        a, b = linearize(s, setup=setup), linearize(s)
        assert np.array_equal(a.A, b.A), s.name
        assert a.spectral_radius == b.spectral_radius and a.verdict == b.verdict


def test_a_point_whose_warnings_rose_is_rerun_by_the_runner(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """MuJoCo warns (and resets the data) where the runner would stop at that step: a point
    whose warning counters rose in a chunk goes to `runner.run`, the others of its batch are
    still rolled out. The warning is simulated: the counters of the second point are raised
    after its second chunk (a real warning needs a state that blows up within one step)."""
    from mujoco import batch

    real = batch.Batch.rollout
    calls: list[int] = []

    def rollout_then_warn(self: batch.Batch, nstep: int, *args: object, **kw: object) -> object:
        out = real(self, nstep, *args, **kw)
        calls.append(nstep)
        if len(calls) == 2:
            self.warning[1, int(mujoco.mjtWarning.mjWARN_BADQACC), 1] += 1
        return out

    monkeypatch.setattr(batch.Batch, "rollout", rollout_then_warn)
    scenarios = [
        load_scenario("pp_hold", [COMPILED, "run.duration=1.2", f"controller.kp={kp}"])
        for kp in (800.0, 1200.0)
    ]
    got = _compare(scenarios, monkeypatch, expect_runner=["pp_hold"])
    assert len(calls) == 3  # chunks of 500, 500 and 200 steps
    assert _text(got[0]) != _text(got[1])
