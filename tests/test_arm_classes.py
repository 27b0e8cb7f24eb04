"""Arm classes (dualarm_sim/arms.py): the UR10e against Universal Robots' numbers, pairs of
different arms, and a user MJCF checked against the arm contract.

UR10e sources are the ones cited in dualarm_sim/models/ur10e.xml: [UR-DH] (standard DH table,
link masses, centres of mass), [UR-SPEC] (torque limits 330/330/150/56/56/56 N m).
"""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import mujoco
import numpy as np
import pytest

from dualarm_sim.paths import MODELS_DIR
from dualarm_sim.runner import run
from dualarm_sim.scenario import load_scenario
from dualarm_sim.scene import ARM_BODIES, ARM_JOINTS, SceneParams, build_scene

UR10E_XML = MODELS_DIR / "ur10e.xml"
UR5E_XML = MODELS_DIR / "ur5e.xml"

# [UR-DH] standard DH, UR10e: metres and radians.
DH_D = (0.1807, 0.0, 0.0, 0.17415, 0.11985, 0.11655)
DH_A = (0.0, -0.6127, -0.57155, 0.0, 0.0, 0.0)
DH_ALPHA = (np.pi / 2, 0.0, 0.0, np.pi / 2, -np.pi / 2, 0.0)
MASSES = (7.369, 13.051, 3.989, 2.1, 1.98, 0.615)  # [kg]
COMS = (  # [m], in DH frame i
    (0.021, 0.0, 0.027),
    (0.38, 0.0, 0.158),
    (0.24, 0.0, 0.068),
    (0.0, 0.007, 0.018),
    (0.0, 0.007, 0.018),
    (0.0, 0.0, -0.026),
)
TORQUE_LIMITS = (330.0, 330.0, 150.0, 56.0, 56.0, 56.0)  # [N m], [UR-SPEC]
# Forward kinematics is a product of six exact rigid transforms: compiled and DH results differ
# only by rounding (~1e-16 per operation); 1e-12 leaves four orders of margin and still catches
# any modelling error (a wrong offset is >= 1e-4 m).
FK_TOL = 1e-12


def _rot_z(theta: float) -> np.ndarray:
    T = np.eye(4)
    c, s = np.cos(theta), np.sin(theta)
    T[:2, :2] = [[c, -s], [s, c]]
    return T


def _dh(theta: float, d: float, a: float, alpha: float) -> np.ndarray:
    """Standard DH link transform Rz(theta) Tz(d) Tx(a) Rx(alpha)."""
    ca, sa = np.cos(alpha), np.sin(alpha)
    return _rot_z(theta) @ np.array([[1, 0, 0, a], [0, ca, -sa, 0], [0, sa, ca, d], [0, 0, 0, 1.0]])


def test_ur10e_comment_states_the_tested_table() -> None:
    """The numbers the XML cites are the ones this file tests against (exact strings)."""
    comment = UR10E_XML.read_text().split("-->")[0]
    for label, values in (("d", DH_D), ("a", DH_A), ("link masses", MASSES)):
        match = re.search(rf"\b{label}\s*=?\s*\(([^)]*)\)", comment)
        assert match, label
        assert tuple(float(x) for x in match.group(1).split(",")) == values, label
    assert "330 N m" in comment and "150 N m" in comment and "56 N m" in comment


def test_ur10e_forward_kinematics_and_coms_equal_dh_product() -> None:
    """Every link frame, centre of mass and the tool site equal the standard-DH product, to
    1e-12 (FK_TOL), at q = 0 and 50 seeded random joint vectors over the full range."""
    model = mujoco.MjModel.from_xml_path(str(UR10E_XML))
    data = mujoco.MjData(model)
    bodies = [model.body(b).id for b in ARM_BODIES]
    tool = model.site("tool").id
    rng = np.random.default_rng(20261216)
    for q in np.vstack([np.zeros(6), rng.uniform(-2 * np.pi, 2 * np.pi, size=(50, 6))]):
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        T = np.eye(4)
        for i in range(6):
            T_body = T @ _rot_z(q[i])
            np.testing.assert_allclose(data.xpos[bodies[i]], T_body[:3, 3], rtol=0, atol=FK_TOL)
            np.testing.assert_allclose(
                data.xmat[bodies[i]].reshape(3, 3), T_body[:3, :3], rtol=0, atol=FK_TOL
            )
            T = T @ _dh(q[i], DH_D[i], DH_A[i], DH_ALPHA[i])
            com = (T @ np.append(COMS[i], 1.0))[:3]
            np.testing.assert_allclose(data.xipos[bodies[i]], com, rtol=0, atol=FK_TOL)
        np.testing.assert_allclose(data.site_xpos[tool], T[:3, 3], rtol=0, atol=FK_TOL)
        np.testing.assert_allclose(
            data.site_xmat[tool].reshape(3, 3), T[:3, :3], rtol=0, atol=FK_TOL
        )


def test_ur10e_masses_and_torque_limits_are_published() -> None:
    """Masses and torque limits equal the cited numbers exactly (parsed constants)."""
    model = mujoco.MjModel.from_xml_path(str(UR10E_XML))
    assert [model.body_mass[model.body(b).id] for b in ARM_BODIES] == list(MASSES)
    joints = [model.joint(j).id for j in ARM_JOINTS]
    np.testing.assert_array_equal(model.jnt_actfrcrange[joints, 1], TORQUE_LIMITS)
    np.testing.assert_array_equal(model.jnt_actfrcrange[joints, 0], -np.array(TORQUE_LIMITS))
    assert model.jnt_actfrclimited[joints].all() and model.jnt_actgravcomp[joints].all()


def test_limp_ur10e_with_gravity_compensation_stays_still() -> None:
    """Both arms UR10e, ctrl = 0, no spring stretch at home: gravity compensation alone holds
    them. After 0.5 s no joint has moved more than 1e-9 rad (the compensation is exact, so
    only round-off of the force balance, ~1e-12 N m, can move them)."""
    scene = build_scene(SceneParams(leader_arm="ur10e", follower_arm="ur10e"))
    data = scene.make_data()
    q0 = data.qpos.copy()
    for _ in range(500):
        mujoco.mj_step(scene.model, data)
    assert np.max(np.abs(data.qpos - q0)) < 1e-9
    np.testing.assert_array_equal(data.warning.number, 0)


def test_ur10e_pairs_have_a_well_conditioned_home() -> None:
    """Every pair of shipped arms homes by reach: base distance 0.30 m + both home reaches,
    zero spring stretch (IK to 1e-9) and sigma_min(J) > 0.1 for each arm."""
    for leader, follower, distance in (("ur10e", "ur5e", 1.135), ("ur5e", "ur10e", 1.135)):
        scene = build_scene(SceneParams(leader_arm=leader, follower_arm=follower))
        assert scene.params.base_distance == pytest.approx(distance, abs=1e-12)
        data = scene.make_data()
        np.testing.assert_allclose(
            data.site_xpos[scene.follower.tool_site],
            data.site_xpos[scene.grasp_site],
            rtol=0,
            atol=1e-9,
        )
        for arm in scene.arms:
            J = np.zeros((6, scene.model.nv))
            mujoco.mj_jacSite(scene.model, data, J[:3], J[3:], arm.tool_site)
            assert np.linalg.svd(J[:, arm.dof_adr], compute_uv=False)[-1] > 0.1


def test_heterogeneous_pp_squeeze_is_analytic_and_certified(tmp_path: Path) -> None:
    """UR10e leader + UR5e follower under PP with a 1 cm mismatch: the squeeze settles at
    ks kp delta / (kp + 2 ks) = 4.7619 N, whatever the arms (THEORY section 5), and the run is
    certified. Tolerance 1e-5 relative (as the UR5e pair's test): at 4 s the force is within
    8e-7 of its limit (the slowest mode decays from 1.4e-5 at 3 s)."""
    scenario = load_scenario("pp_squeeze", ["model.leader_arm=ur10e"])
    s = run(scenario, out_dir=tmp_path / "run").summary
    ks, kp, delta = scenario.model.ks, scenario.controller.kp[0], scenario.targets.squeeze
    assert s["verdict"] == "certified", s
    assert s["converged_at_s"] is not None
    assert s["final_internal_force_N"] == pytest.approx(ks * kp * delta / (kp + 2 * ks), rel=1e-5)


# -- user MJCF and the contract -------------------------------------------------------------
def test_user_mjcf_equal_to_a_shipped_arm_gives_the_same_run(tmp_path: Path) -> None:
    """ur5e.xml written out as a user file, with a `home` keyframe at the UR home guess
    (normalised by the scene builder: actuators replaced, joints renamed, the keyframe read as
    the IK guess and dropped) gives bit for bit the same run as the shipped name: the same V
    at every step of 0.2 s with a joint-velocity kick and the same states."""
    user = tmp_path / "my_arm.xml"
    key = '<keyframe><key name="home" qpos="2.5802 -2.0007 2.1263 -0.1256 1.0094 1.5708"/>'
    user.write_text(UR5E_XML.read_text().replace("</mujoco>", key + "</keyframe></mujoco>"))
    results = []
    kick = "initial.leader_qvel=[0.1,0,0,0,0,0]"
    for i, arm in enumerate(("ur5e", str(user))):
        scenario = load_scenario("pp_hold", [f"model.follower_arm={arm}", "run.duration=0.2", kick])
        results.append(run(scenario, out_dir=tmp_path / f"run{i}", keep_series=True))
    a, b = (r.monitor.series().fields["V"] for r in results)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(results[0].monitor.qpos, results[1].monitor.qpos)
    assert results[1].setup.scene.model.nkey == 1  # only the scene's own home keyframe


def _variant(tmp_path: Path, name: str, old: str, new: str) -> Path:
    text = UR5E_XML.read_text()
    assert old in text
    path = tmp_path / f"{name}.xml"
    path.write_text(text.replace(old, new, 1))
    return path


SEVEN_JOINTS = (
    '<site name="tool"',
    '<body name="extra" pos="0 0 0.05"><joint name="wrist_4" class="size1"/>'
    '<inertial pos="0 0 0" mass="0.1" diaginertia="1e-4 1e-4 1e-4"/></body>\n<site name="tool"',
)
VIOLATIONS = {
    "seven_joints": (SEVEN_JOINTS, "has 7 joints; the arm must have exactly six hinge joints"),
    "no_tool": (('<site name="tool"', '<site name="flange"'), "has no site named 'tool'"),
    "free_joint": (('childclass="ur5e">', 'childclass="ur5e"><freejoint/>'), "has a free joint"),
    "mesh_asset": (
        (
            '<mujoco model="ur5e">',
            '<mujoco model="ur5e"><asset><mesh name="m" vertex="0 0 0 1 0 0 0 1 0 0 0 1"/></asset>',
        ),
        "has meshes; a user arm's geoms must be primitives",
    ),
    "no_torque_limit": (
        ('<joint actuatorfrcrange="-28 28"/>', "<joint/>"),
        "no torque limit on joint(s) wrist_1, wrist_2, wrist_3",
    ),
}


@pytest.mark.parametrize("case", VIOLATIONS, ids=VIOLATIONS.keys())
def test_contract_violation_refused_with_its_rule(tmp_path: Path, case: str) -> None:
    """Each broken rule: exit 2, one line on stderr naming the key and the rule, nothing
    written in the requested run directory."""
    (old, new), message = VIOLATIONS[case]
    path = _variant(tmp_path, case, old, new)
    out = tmp_path / "out"
    proc = subprocess.run(
        [sys.executable, "-m", "dualarm_sim.cli", "run", "pp_hold", "--quiet",
         "--set", f"model.leader_arm={path}", "--out", str(out)],
        capture_output=True, text=True, check=False,
    )  # fmt: skip
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert "model.leader_arm" in lines[0] and message in lines[0], lines[0]
    assert not out.exists() or not any(out.iterdir())
