"""Arm classes: the shipped arms by name, or a user's MJCF checked against the arm contract.

An arm class is one 6-DOF serial arm as an MJCF file plus what the scene builder needs to place
it (DESIGN.md: arm classes sit next to the model layer). ``model.leader_arm`` and
``model.follower_arm`` name a shipped class (`SHIPPED`) or give a path to an MJCF file.

The contract a user MJCF must meet (each rule refused with its own one-line message):

1. no free (or ball, or slide) joint: the arm is fixed to the world at its base;
2. exactly six joints, all hinges, forming one serial chain (each joint's body a descendant of
   the previous joint's body, one joint per body);
3. a site named ``tool`` at the flange, on the sixth joint's body or a body fixed to it;
4. a torque limit on every joint: the joint's ``actuatorfrcrange``, or a ``forcerange`` on an
   actuator that drives it (then used as the joint's actuatorfrcrange);
5. no file assets (meshes, textures, height fields, skins): the run's model.xml is one
   self-contained MJCF text, so geoms must be primitives.

The scene builder then renames the six joints and their bodies to the canonical UR names
(`CANONICAL_JOINTS`, `CANONICAL_BODIES`), replaces every actuator by a unit-gear torque motor
per joint, routes gravity compensation through the actuators (``actuatorgravcomp``) and sets
the armature to ``model.armature`` where the file gives none. Its home guess is the file's
``home`` keyframe if it has one, else the UR5e's; the file's keyframes are then dropped (the
scene has one ``home`` keyframe of its own).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

import dualarm_sim.paths as paths
from dualarm_sim.errors import DualArmError

CANONICAL_JOINTS: tuple[str, ...] = (
    "shoulder_pan",
    "shoulder_lift",
    "elbow",
    "wrist_1",
    "wrist_2",
    "wrist_3",
)
CANONICAL_BODIES: tuple[str, ...] = (
    "shoulder_link",
    "upper_arm_link",
    "forearm_link",
    "wrist_1_link",
    "wrist_2_link",
    "wrist_3_link",
)
# Joint angles [rad] that put a UR flange in front of its base pointing +x, elbow up (UR5e: at
# (0.35, 0, 0.40) m, sigma_min(J) = 0.139, MUJOCO_NOTES). Initial guess for the home IK.
UR_HOME_GUESS: tuple[float, ...] = (2.5802, -2.0007, 2.1263, -0.1256, 1.0094, 1.5708)
# A user arm's home flange distance from its base, as a fraction of its straight reach (the sum
# of the link offsets from joint 2 to the tool site), rounded to 1 mm: the UR5e's 0.35 m /
# 1.1498 m (the UR10e's 0.485 m follows from it too).
HOME_REACH_FRACTION: float = 0.3044


class ArmError(DualArmError, ValueError):
    """An arm class that cannot be used; ``field`` is the scenario key ("model.leader_arm")."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(field, f"{field}: {message}")


@dataclass(frozen=True)
class ArmClass:
    """One arm class. name: the shipped name or the file path as given. mjcf: the file.
    q_home_guess [rad] (6,): start of the home IK. home_reach [m]: horizontal distance of the
    flange from the base at home (the default base distance is 0.30 m + both home reaches).
    shipped: False for a user file (the scene builder then normalises it, see module doc)."""

    name: str
    mjcf: Path
    q_home_guess: tuple[float, ...]
    home_reach: float
    shipped: bool


# The UR10e home reach scales the UR5e's 0.35 m by the ratio of straight reaches
# (1.5948 m / 1.1498 m, from the DH tables), so its elbow folds about as far.
SHIPPED: dict[str, ArmClass] = {
    "ur5e": ArmClass("ur5e", paths.MODELS_DIR / "ur5e.xml", UR_HOME_GUESS, 0.35, True),
    "ur10e": ArmClass("ur10e", paths.MODELS_DIR / "ur10e.xml", UR_HOME_GUESS, 0.485, True),
}


def _descends(body: mujoco.MjsBody | None, ancestor: mujoco.MjsBody) -> bool:
    """True if ``body`` is ``ancestor`` or below it (bodies compared by name)."""
    while body is not None:
        if body.name == ancestor.name:
            return True
        body = body.parent
    return False


def _chain(spec: mujoco.MjSpec, field: str, where: str) -> list[mujoco.MjsJoint]:
    """The six hinge joints, base to tip, or ArmError naming the broken rule."""
    joints = list(spec.joints)
    for j in joints:
        if j.type == mujoco.mjtJoint.mjJNT_FREE:
            raise ArmError(field, f"{where}: has a free joint ({j.name or 'unnamed'}); the arm "
                           "must be fixed to the world at its base (contract rule 1)")  # fmt: skip
    for j in joints:
        if j.type != mujoco.mjtJoint.mjJNT_HINGE:
            kind = mujoco.mjtJoint(j.type).name.removeprefix("mjJNT_").lower()
            raise ArmError(field, f"{where}: joint {j.name or 'unnamed'} is a {kind} joint; "
                           "all six joints must be hinges (contract rule 2)")  # fmt: skip
    if len(joints) != 6:
        raise ArmError(field, f"{where}: has {len(joints)} joints; the arm must have exactly "
                       "six hinge joints in one serial chain (contract rule 2)")  # fmt: skip
    bodies = [j.parent for j in joints]
    for i in range(1, 6):
        if bodies[i].name == bodies[i - 1].name or not _descends(bodies[i], bodies[i - 1]):
            raise ArmError(field, f"{where}: joints {joints[i - 1].name} and {joints[i].name} "
                           "are not one serial chain (one joint per body, each body a "
                           "descendant of the previous one; contract rule 2)")  # fmt: skip
    return joints


def _torque_limits(spec: mujoco.MjSpec, joints: list[mujoco.MjsJoint]) -> np.ndarray:
    """Per-joint torque limit [N m] (6,), NaN where neither joint nor actuator gives one."""
    limits = np.full(6, np.nan)
    names = [j.name for j in joints]
    for i, j in enumerate(joints):
        if j.actfrclimited != mujoco.mjtLimited.mjLIMITED_FALSE and j.actfrcrange[1] > 0:
            limits[i] = float(min(-j.actfrcrange[0], j.actfrcrange[1]))
    for act in spec.actuators:
        if act.target in names and act.forcelimited != mujoco.mjtLimited.mjLIMITED_FALSE:
            i = names.index(act.target)
            if np.isnan(limits[i]) and act.forcerange[1] > 0:
                limits[i] = float(min(-act.forcerange[0], act.forcerange[1]))
    return limits


def check_contract(spec: mujoco.MjSpec, field: str, where: str) -> list[mujoco.MjsJoint]:
    """Check a user arm against the contract (module doc); return its joints base to tip."""
    joints = _chain(spec, field, where)
    for kind in ("meshes", "textures", "hfields", "skins"):
        if len(getattr(spec, kind)):
            msg = f"{where}: has {kind}; a user arm's geoms must be primitives (the run's "
            raise ArmError(field, msg + "model.xml is self-contained MJCF; contract rule 5)")
    tool = spec.site("tool")
    if tool is None:
        raise ArmError(field, f"{where}: has no site named 'tool' at the flange (contract "
                       "rule 3)")  # fmt: skip
    if not _descends(tool.parent, joints[5].parent):
        raise ArmError(field, f"{where}: site 'tool' is not on the body of the sixth joint "
                       f"({joints[5].name}) or below it (contract rule 3)")  # fmt: skip
    limits = _torque_limits(spec, joints)
    missing = [j.name or f"joint {i + 1}" for i, j in enumerate(joints) if np.isnan(limits[i])]
    if missing:
        raise ArmError(field, f"{where}: no torque limit on joint(s) {', '.join(missing)} "
                       "(set the joint's actuatorfrcrange or an actuator's forcerange; "
                       "contract rule 4)")  # fmt: skip
    return joints


def _load(path: Path, field: str) -> mujoco.MjSpec:
    try:
        return mujoco.MjSpec.from_file(str(path))
    except Exception as exc:  # MuJoCo raises ValueError with the parser's message
        text = " ".join(str(exc).split())
        raise ArmError(field, f"{path}: not a loadable MJCF file ({text})") from None


def resolve(name: str, field: str) -> ArmClass:
    """The arm class a scenario names: a shipped name or a path to an MJCF file."""
    if name in SHIPPED:
        return SHIPPED[name]
    if not name.endswith(".xml"):
        allowed = ", ".join(SHIPPED)
        raise ArmError(field, f"must be one of {allowed} or a path to an MJCF .xml file, "
                       f"got {name!r}")  # fmt: skip
    path = Path(name)
    if not path.is_file():
        raise ArmError(field, f"arm file not found: {path}")
    spec = _load(path, field)
    joints = check_contract(spec, field, str(path))
    model = spec.compile()
    data = mujoco.MjData(model)
    guess = UR_HOME_GUESS
    if model.nkey and "home" in [model.key(i).name for i in range(model.nkey)]:
        guess = tuple(float(x) for x in model.key("home").qpos[:6])
    mujoco.mj_kinematics(model, data)
    # straight reach: sum of the offsets from joint 2's axis point to the tool site, at q = 0
    points = [data.xanchor[model.joint(j.name).id] for j in joints[1:]]
    points.append(data.site_xpos[model.site("tool").id])
    reach = float(sum(np.linalg.norm(b - a) for a, b in itertools.pairwise(points)))
    if not math.isfinite(reach) or reach <= 0:
        raise ArmError(field, f"{path}: the tool site coincides with joint 2 (zero reach)")
    # rounded to the millimetre: a hand-written copy of a shipped arm homes exactly like it
    return ArmClass(name, path, guess, round(HOME_REACH_FRACTION * reach, 3), False)


def arm_spec(arm: ArmClass, field: str, armature: float) -> mujoco.MjSpec:
    """The arm's MjSpec in canonical form: joints and their bodies named as a UR, one
    unit-gear torque motor per joint named like it, torque limits on the joints, gravity
    compensation through the actuators, armature where missing (user files only; a shipped
    file is already in this form and only gets ``armature``)."""
    spec = _load(arm.mjcf, field)
    if arm.shipped:
        for joint in spec.joints:
            joint.armature = armature
        return spec
    joints = check_contract(spec, field, str(arm.mjcf))
    limits = _torque_limits(spec, joints)
    for act in list(spec.actuators):
        spec.delete(act)
    for key in list(spec.keys):  # its home keyframe was read as the IK guess (`resolve`)
        spec.delete(key)
    for i, joint in enumerate(joints):
        joint.parent.name = CANONICAL_BODIES[i]
        joint.name = CANONICAL_JOINTS[i]
        joint.actfrcrange = [-limits[i], limits[i]]
        joint.actfrclimited = mujoco.mjtLimited.mjLIMITED_TRUE
        joint.actgravcomp = True
        if joint.armature == 0.0:
            joint.armature = armature
        spec.add_actuator(
            name=CANONICAL_JOINTS[i],
            target=CANONICAL_JOINTS[i],
            trntype=mujoco.mjtTrn.mjTRN_JOINT,
            gear=[1, 0, 0, 0, 0, 0],
            ctrllimited=mujoco.mjtLimited.mjLIMITED_FALSE,
        )
    return spec


def moving_bodies(spec: mujoco.MjSpec) -> list[mujoco.MjsBody]:
    """Every body at or below the first joint's body (they get gravity compensation)."""
    first = spec.joints[0].parent
    return [b for b in spec.bodies if b.name != "world" and _descends(b, first)]
