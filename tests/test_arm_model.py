"""One UR5e-class arm (dualarm_sim/models/ur5e.xml alone) against Universal Robots' numbers.

Sources are the ones cited in the XML's header comment: [UR-DH] (standard DH table, link masses,
centres of mass), [UR-SPEC] (joint torque limits), [MENAGERIE] (armature 0.1 kg m^2).
"""

from __future__ import annotations

import re

import mujoco
import numpy as np
import pytest

from dualarm_sim.paths import MODELS_DIR
from dualarm_sim.scene import ARM_BODIES, ARM_JOINTS

UR5E_XML = MODELS_DIR / "ur5e.xml"

# [UR-DH] standard DH, UR5e: metres and radians.
DH_D = (0.1625, 0.0, 0.0, 0.1333, 0.0997, 0.0996)
DH_A = (0.0, -0.425, -0.3922, 0.0, 0.0, 0.0)
DH_ALPHA = (np.pi / 2, 0.0, 0.0, np.pi / 2, -np.pi / 2, 0.0)
MASSES = (3.761, 8.058, 2.846, 1.37, 1.3, 0.365)  # [kg]
COMS = (  # [m], in DH frame i
    (0.0, -0.02561, 0.00193),
    (0.2125, 0.0, 0.11336),
    (0.15, 0.0, 0.0265),
    (0.0, -0.0018, 0.01634),
    (0.0, 0.0018, 0.01634),
    (0.0, 0.0, -0.001159),
)
# [UR-SPEC] size-3 joints (base, shoulder, elbow) 150 N m, size-1 joints (wrists) 28 N m.
TORQUE_LIMITS = (150.0, 150.0, 150.0, 28.0, 28.0, 28.0)
ARMATURE = 0.1  # [kg m^2], [MENAGERIE]
# The XML's inertia model: solid cylinder (radius [m], length [m], axis index in the body frame).
CYLINDERS = ((0.06, 0.15, 1), (0.06, 0.425, 0), (0.045, 0.3922, 0), (0.045, 0.12, 1))
CYLINDERS += ((0.045, 0.12, 1), (0.045, 0.04, 2))

# Forward kinematics is a product of six exact rigid transforms: compiled and DH results differ
# only by floating-point rounding (~1e-16 per operation), so 1e-12 m / 1e-12 leaves four orders
# of margin and still catches any modelling error (a wrong offset is >= 1e-4 m).
FK_TOL = 1e-12


@pytest.fixture(scope="module")
def arm() -> tuple[mujoco.MjModel, mujoco.MjData]:
    model = mujoco.MjModel.from_xml_path(str(UR5E_XML))
    return model, mujoco.MjData(model)


def _rot_z(theta: float) -> np.ndarray:
    T = np.eye(4)
    c, s = np.cos(theta), np.sin(theta)
    T[:2, :2] = [[c, -s], [s, c]]
    return T


def _dh(theta: float, d: float, a: float, alpha: float) -> np.ndarray:
    """Standard DH link transform Rz(theta) Tz(d) Tx(a) Rx(alpha)."""
    ca, sa = np.cos(alpha), np.sin(alpha)
    link = np.array([[1, 0, 0, a], [0, ca, -sa, 0], [0, sa, ca, d], [0, 0, 0, 1.0]])
    return _rot_z(theta) @ link


def _number(token: str) -> float:
    """A number as the comment writes it: a decimal, or +-pi/k."""
    token = token.strip()
    if "pi" not in token:
        return float(token)
    sign = -1.0 if token.startswith("-") else 1.0
    return sign * np.pi / float(token.split("/")[1])


def _tuple_after(label: str, text: str) -> tuple[float, ...]:
    match = re.search(rf"\b{label}\s*=?\s*\(([^)]*)\)", text)
    assert match, f"{label} (...) not found in the ur5e.xml comment"
    return tuple(_number(x) for x in match.group(1).split(","))


def test_xml_comment_states_the_published_table() -> None:
    """The table the XML cites is the one this file tests against (exact decimal strings)."""
    comment = UR5E_XML.read_text().split("-->")[0]
    assert _tuple_after("d", comment) == DH_D
    assert _tuple_after("a", comment) == DH_A
    assert _tuple_after("alpha", comment) == DH_ALPHA
    assert _tuple_after("link masses", comment) == MASSES


def test_forward_kinematics_equals_dh_product(arm) -> None:
    """Every link frame and the tool site equal the standard-DH product, to 1e-12 (FK_TOL).

    MuJoCo's body i carries link i; its frame is DH frame i-1 rotated by q_i about z, and the
    tool site is DH frame 6 (the flange). Checked at 50 seeded random joint vectors over the
    full joint range, plus q = 0.
    """
    model, data = arm
    bodies = [model.body(b).id for b in ARM_BODIES]
    tool = model.site("tool").id
    rng = np.random.default_rng(20240611)
    samples = np.vstack([np.zeros(6), rng.uniform(-2 * np.pi, 2 * np.pi, size=(50, 6))])
    for q in samples:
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
            # centre of mass of link i, published in DH frame i (same rounding argument)
            com = (T @ np.append(COMS[i], 1.0))[:3]
            np.testing.assert_allclose(data.xipos[bodies[i]], com, rtol=0, atol=FK_TOL)
        np.testing.assert_allclose(data.site_xpos[tool], T[:3, 3], rtol=0, atol=FK_TOL)
        np.testing.assert_allclose(
            data.site_xmat[tool].reshape(3, 3), T[:3, :3], rtol=0, atol=FK_TOL
        )


def test_link_masses_are_published(arm) -> None:
    """Link masses equal [UR-DH] exactly: both are parsed from the same decimal strings."""
    model, _ = arm
    masses = [model.body_mass[model.body(b).id] for b in ARM_BODIES]
    assert masses == list(MASSES)


def test_link_inertias_are_the_stated_cylinders(arm) -> None:
    """body_inertia = solid cylinder of the published mass with the (r, l, axis) the XML states.

    Tolerance 5e-6 relative: the XML stores the tensors with 6 significant digits.
    The principal axes are the body axes (iquat identity, to rounding 1e-15).
    """
    model, _ = arm
    for name, mass, (r, length, axis) in zip(ARM_BODIES, MASSES, CYLINDERS, strict=True):
        body = model.body(name).id
        expected = np.full(3, mass * (3 * r**2 + length**2) / 12.0)
        expected[axis] = mass * r**2 / 2.0
        np.testing.assert_allclose(model.body_inertia[body], expected, rtol=5e-6, err_msg=name)
        np.testing.assert_allclose(model.body_iquat[body], [1, 0, 0, 0], atol=1e-15)


def test_joint_limits_armature_and_actuators(arm) -> None:
    """actuatorfrcrange +-150/150/150/28/28/28 N m (enforced), armature 0.1, unit-gear motors.

    Exact comparisons: these are parsed constants, no arithmetic.
    """
    model, _ = arm
    joints = [model.joint(j).id for j in ARM_JOINTS]
    limits = model.jnt_actfrcrange[joints]
    np.testing.assert_array_equal(limits[:, 1], TORQUE_LIMITS)
    np.testing.assert_array_equal(limits[:, 0], -np.array(TORQUE_LIMITS))
    assert model.jnt_actfrclimited[joints].all()  # the range is enforced, not just declared
    assert model.jnt_actgravcomp[joints].all()  # gravity compensation counts against it
    np.testing.assert_array_equal(model.dof_armature[model.jnt_dofadr[joints]], ARMATURE)
    np.testing.assert_array_equal(model.dof_damping[model.jnt_dofadr[joints]], 0.0)
    assert model.nu == 6
    for j in ARM_JOINTS:
        act = model.actuator(j)
        assert act.trnid[0] == model.joint(j).id
        assert act.gear[0] == 1.0
        assert not model.actuator_ctrllimited[act.id]
