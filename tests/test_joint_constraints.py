"""Real joints: dry friction (model.joint_frictionloss) and joint limits, booked in the audit as
the constraint power P_constraint = qd . qfrc_constraint (weighted like the arm's kinetic
energy in V).

Measured (RK4, 1 ms): pp_step with 0.5 N m friction closes to 1.8e-5 relative with the term,
8e-2 without; a wrist hitting a narrowed joint range closes to 1.5e-5 with it, 9e-2 without.
Friction and limits make the dynamics non-smooth, so the audit is two decades looser than a
smooth run's (~1e-6), still well inside the verdict's RK4 tolerance (1e-3): the tests allow
1e-4.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from dualarm_sim.monitor.verdict import AUDIT_REL_TOL
from dualarm_sim.paths import MODELS_DIR
from dualarm_sim.runner import RunResult, run
from dualarm_sim.scenario import load_scenario
from dualarm_sim.scene import SceneParams, build_scene

CLOSED = 1e-4  # relative audit residual allowed with friction or a limit (see module doc)


def _without(result: RunResult, term: str) -> float:
    """The verdict's relative rms residual had ``term`` not been booked."""
    series = result.monitor.series()
    f, a = series.fields, series.audited
    scale = np.abs(f["dVdt_predicted"]) + np.abs(f["P_known"]) + np.abs(f["dKdt"])
    residual = f["residual"] + f[term]
    return float(np.sqrt(np.mean(residual[a] ** 2) / np.mean(scale[a] ** 2)))


def test_frictionloss_key_sets_every_arm_joint() -> None:
    """model.joint_frictionloss [N m] reaches every arm dof; unset keeps the file's (0)."""
    assert np.all(build_scene(SceneParams()).model.dof_frictionloss == 0.0)
    scene = build_scene(SceneParams(joint_frictionloss=0.7, leader_arm="ur10e"))
    np.testing.assert_array_equal(scene.model.dof_frictionloss, 0.7)


def test_friction_is_booked_as_dissipation(tmp_path: Path) -> None:
    """0.5 N m of dry friction on every joint of pp_step: P_constraint is never positive
    (dry friction only dissipates), really acts (< -0.1 W at its peak), the audit closes with
    it and fails without it, and the run is certified."""
    scenario = load_scenario("pp_step", ["model.joint_frictionloss=0.5", "run.duration=1.5"])
    result = run(scenario, out_dir=tmp_path / "run", keep_series=True)
    s, f = result.summary, result.monitor.series().fields
    assert s["verdict"] == "certified", s
    assert s["audit_residual_rel_rms"] <= CLOSED
    assert np.max(f["P_constraint"]) <= 0.0 and np.min(f["P_constraint"]) < -0.1
    assert _without(result, "P_constraint") > AUDIT_REL_TOL["RK4"]


def test_joint_limit_is_booked(tmp_path: Path) -> None:
    """A follower whose wrist 3 may only turn within [1.45, 1.6] rad (home 1.5708), kicked at
    4 rad/s: it runs into the limit (qpos beyond 1.6 by the soft constraint's penetration),
    the audit closes with P_constraint (stencils across the limit engaging or releasing are
    not audited, like setpoint jumps) and fails without it."""
    text = (MODELS_DIR / "ur5e.xml").read_text()
    old = '<joint name="wrist_3" class="size1"/>'
    assert old in text
    arm = tmp_path / "limited.xml"
    arm.write_text(text.replace(old, '<joint name="wrist_3" class="size1" range="1.45 1.6"/>'))
    scenario = load_scenario(
        "pp_hold",
        [f"model.follower_arm={arm}", "run.duration=0.6", "initial.follower_qvel=[0,0,0,0,0,4]"],
    )
    result = run(scenario, out_dir=tmp_path / "run", keep_series=True)
    s = result.summary
    follower_wrist_3 = result.setup.scene.follower.qpos_adr[5]
    assert np.max(result.monitor.qpos[:, follower_wrist_3]) > 1.6
    assert np.any(result.monitor.series().fields["P_constraint"] != 0.0)
    assert s["audit_residual_rel_rms"] <= CLOSED, s["audit_residual_rel_rms"]
    assert s["verdict"] == "certified", s
    assert _without(result, "P_constraint") > AUDIT_REL_TOL["RK4"]


@pytest.mark.parametrize("name", ["pp_hold", "pf_hold"])
def test_no_constraint_no_cost(tmp_path: Path, name: str) -> None:
    """Without friction and away from the limits no constraint row is active: P_constraint is
    exactly zero and the constraint stage never runs (the default runs are unchanged)."""
    result = run(
        load_scenario(name, ["run.duration=0.1"]), out_dir=tmp_path / "run", keep_series=True
    )
    assert np.all(result.monitor.n_constraints == 0)
    assert np.all(result.monitor.series().fields["P_constraint"] == 0.0)


def test_compiled_monitor_books_a_joint_limit_like_the_python_monitor(tmp_path: Path) -> None:
    """The monitor sensor's rows carry no constraint force: states with a joint at its limit
    are evaluated from the rows like `observe` evaluates them (EnergyMonitor._rows_constraints).
    Tolerance: none for P_constraint (the same numbers through the same numpy code on both);
    1e-10 [J, W] for the fields the C audit computes (another summation order: last bits,
    amplified by the dV/dt stencils, as in tests/test_compiled_monitor.py)."""
    text = (MODELS_DIR / "ur5e.xml").read_text()
    old = '<joint name="wrist_3" class="size1"/>'
    arm = tmp_path / "limited.xml"
    arm.write_text(text.replace(old, '<joint name="wrist_3" class="size1" range="1.45 1.6"/>'))
    scenario = load_scenario(
        "pp_hold",
        [f"model.follower_arm={arm}", "run.duration=0.3", "initial.follower_qvel=[0,0,0,0,0,4]"],
    )
    a = run(scenario, out_dir=tmp_path / "c", compiled_monitor=True, keep_series=True)
    b = run(scenario, out_dir=tmp_path / "p", compiled_monitor=False, keep_series=True)
    assert a.setup.backend == "compiled"
    fa, fb = a.monitor.series().fields, b.monitor.series().fields
    assert np.any(fa["P_constraint"] != 0.0)
    np.testing.assert_array_equal(fa["P_constraint"], fb["P_constraint"])
    for name in fb:
        np.testing.assert_allclose(fa[name], fb[name], rtol=0, atol=1e-10, err_msg=name)
    np.testing.assert_array_equal(a.monitor.audited, b.monitor.audited)
    np.testing.assert_array_equal(a.monitor.n_constraints, b.monitor.n_constraints)
