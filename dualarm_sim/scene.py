"""Build the dual-arm scene: two 6-DOF arms, a rigid load and a spring force sensor.

The two arms are arm classes (arms.py: a shipped UR5e or UR10e, or a user MJCF meeting the arm
contract), possibly different ones.

THEORY section 1. Arm 1 (leader, prefix ``leader/``) carries the load rigidly on its flange;
arm 2 (follower, prefix ``follower/``) holds the load's far end through the force sensor, a
spring of stiffness ``ks`` [N/m] and ``kr`` [N m/rad] between the load's grasp frame ``g`` and
the follower's tool frame.

The spring is seven zero-rest-length spatial tendons (MUJOCO_NOTES, "Modelling the spring force
sensor"): one between the two frame origins (stiffness ``k_c``) and six between sites at
``+-r`` along each frame axis (stiffness ``k_o``). Their energy is exactly
``1/2 ks |dp|^2 + kr (1 - cos theta)`` with ``ks = k_c + 6 k_o`` and ``kr = 4 k_o r^2``,
MuJoCo counts it in ``data.energy``, and a native force/torque sensor on a massless child body
of the follower's flange reads the spring wrench.

Gravity compensation (the paper's ``G`` terms in (4.12), (4.13), (4.47)) is MuJoCo's own:
``gravcomp`` on every arm body, routed through the actuators (``actuatorgravcomp``) so the
joint's ``actuatorfrcrange`` [N m] clamps the total torque, as on a real robot. The load's
``gravcomp`` is ``load_mass_estimate / load_mass``, so a wrong load mass in the gravity model
is a scenario parameter.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field

import mujoco
import numpy as np

import dualarm_sim.arms as arms
import dualarm_sim.paths as paths
from dualarm_sim.arms import ArmClass
from dualarm_sim.errors import DualArmError
from dualarm_sim.kinematics import solve_site_pose

ARM_NAMES: tuple[str, str] = ("leader", "follower")
ARM_JOINTS: tuple[str, ...] = arms.CANONICAL_JOINTS
ARM_BODIES: tuple[str, ...] = arms.CANONICAL_BODIES
BASE_GAP: float = 0.30  # [m] default base distance = BASE_GAP + both arms' home reach
HOME_HEIGHT: float = 0.40  # [m] height of the load axis at home
INTEGRATORS: dict[str, int] = {
    "Euler": mujoco.mjtIntegrator.mjINT_EULER,
    "implicitfast": mujoco.mjtIntegrator.mjINT_IMPLICITFAST,
    "RK4": mujoco.mjtIntegrator.mjINT_RK4,
}
# Rx(pi) as a (w, x, y, z) quaternion: the grasp frame faces back along the load, so at zero
# stretch it coincides with the follower's tool frame, whose z axis points at the leader.
QUAT_RX_PI: tuple[float, ...] = (0.0, 1.0, 0.0, 0.0)
SPRING_AXES: tuple[str, ...] = ("+x", "-x", "+y", "-y", "+z", "-z")


class SceneError(DualArmError, ValueError):
    """The scene cannot be built from these parameters (unreachable pose, singular start)."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(field, f"{field}: {message}")


@dataclass(frozen=True)
class SceneParams:
    """Physical parameters of the scene. Units in brackets.

    ks: sensor translational stiffness [N/m]. kr: sensor rotational stiffness [N m/rad].
    load_mass [kg], load_length [m] (flange to grasp frame), load_radius [m].
    base_distance: distance between the arm bases along world x [m]; None = BASE_GAP + the
    two arm classes' home reach (1.0 m for two UR5e), resolved on construction.
    leader_arm, follower_arm: arm class names or MJCF paths (arms.py).
    joint_frictionloss: dry friction on every arm joint [N m]; None = the arm file's own.
    integrator: "Euler", "implicitfast" or "RK4". timestep [s].
    armature: reflected rotor inertia per joint [kg m^2]. joint_damping [N m s/rad].
    gravity: magnitude of gravity along -z [m/s^2].
    load_mass_estimate: load mass the gravity compensation uses [kg]; None = exact.
    torque_limit_scale: factor in (0, 1] on every joint's published torque limit [-].
    gravity_compensation: False turns MuJoCo's gravity compensation off (limp-arm tests).
    """

    ks: float = 1.0e4
    kr: float = 50.0
    load_mass: float = 2.0
    load_length: float = 0.30
    load_radius: float = 0.02
    base_distance: float | None = None
    integrator: str = "RK4"
    timestep: float = 0.001
    armature: float = 0.1
    joint_damping: float = 0.0
    gravity: float = 9.81
    load_mass_estimate: float | None = None
    torque_limit_scale: float = 1.0
    gravity_compensation: bool = True
    leader_arm: str = "ur5e"
    follower_arm: str = "ur5e"
    joint_frictionloss: float | None = None
    arm_classes: tuple[ArmClass, ArmClass] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        try:
            leader = arms.resolve(self.leader_arm, "model.leader_arm")
            follower = arms.resolve(self.follower_arm, "model.follower_arm")
        except arms.ArmError as err:
            raise SceneError(err.field, str(err).removeprefix(f"{err.field}: ")) from None
        object.__setattr__(self, "arm_classes", (leader, follower))
        if self.base_distance is None:
            distance = BASE_GAP + (leader.home_reach + follower.home_reach)  # 1.0 for UR5e
            object.__setattr__(self, "base_distance", distance)
        positive = ("ks", "load_mass", "load_length", "load_radius", "base_distance", "timestep")
        for name in positive:
            if not getattr(self, name) > 0:
                raise SceneError(f"model.{name}", f"must be > 0, got {getattr(self, name)}")
        if self.joint_frictionloss is not None and not self.joint_frictionloss >= 0:
            raise SceneError(
                "model.joint_frictionloss", f"must be >= 0, got {self.joint_frictionloss}"
            )
        for name in ("kr", "armature", "joint_damping", "gravity"):
            if not getattr(self, name) >= 0:
                raise SceneError(f"model.{name}", f"must be >= 0, got {getattr(self, name)}")
        if not 0 < self.torque_limit_scale <= 1:
            raise SceneError(
                "model.torque_limit_scale", f"must be in (0, 1], got {self.torque_limit_scale}"
            )
        if self.integrator not in INTEGRATORS:
            allowed = ", ".join(INTEGRATORS)
            raise SceneError("model.integrator", f"must be one of {allowed}, got {self.integrator}")

    @property
    def distance(self) -> float:
        """The resolved base distance [m] (never None after construction)."""
        assert self.base_distance is not None
        return self.base_distance

    @property
    def spring_radius(self) -> float:
        """Offset r [m] of the six rotational-spring tendon sites; needs r >= sqrt(1.5 kr/ks)."""
        return max(0.05, math.sqrt(1.5 * self.kr / self.ks))

    @property
    def spring_k_offset(self) -> float:
        """Stiffness k_o [N/m] of each of the six offset tendons: kr = 4 k_o r^2."""
        return self.kr / (4.0 * self.spring_radius**2)

    @property
    def spring_k_centre(self) -> float:
        """Stiffness k_c [N/m] of the centre tendon: ks = k_c + 6 k_o (0 when r is at its
        minimum; round-off must not make it negative)."""
        return max(self.ks - 6.0 * self.spring_k_offset, 0.0)


@dataclass(frozen=True)
class ArmHandles:
    """Indices of one arm in the compiled model. Arrays have shape (6,)."""

    name: str
    qpos_adr: np.ndarray
    dof_adr: np.ndarray
    actuator_ids: np.ndarray
    ctrl_adr: np.ndarray
    body_ids: np.ndarray
    tool_site: int
    torque_limit: np.ndarray  # [N m] per joint, from the joint's actuatorfrcrange


@dataclass(frozen=True)
class Scene:
    """A compiled scene and the named handles a controller or monitor needs."""

    params: SceneParams
    model: mujoco.MjModel
    xml: str  # the MJCF the model was compiled from: compiling it again gives the same model
    leader: ArmHandles
    follower: ArmHandles
    load_body: int
    grasp_site: int  # frame g on the load
    sensor_site: int  # frame of the force/torque sensor on the follower flange
    force_sensor_adr: int  # sensordata address of the 3-axis force reading (site frame)
    torque_sensor_adr: int
    spring_tendons: np.ndarray  # (7,) tendon ids
    q_home: np.ndarray  # (nq,) [rad]
    arms: tuple[ArmHandles, ArmHandles] = field(init=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "arms", (self.leader, self.follower))

    def make_data(self, *, keyframe: str = "home") -> mujoco.MjData:
        """A new MjData at the named keyframe, with kinematics computed (no control run)."""
        data = mujoco.MjData(self.model)
        mujoco.mj_resetDataKeyframe(self.model, data, self.model.key(keyframe).id)
        mujoco.mj_fwdPosition(self.model, data)
        return data


def _arm_spec(params: SceneParams, arm_class: ArmClass, field: str) -> mujoco.MjSpec:
    try:
        arm = arms.arm_spec(arm_class, field, params.armature)
    except arms.ArmError as err:
        raise SceneError(err.field, str(err).removeprefix(f"{err.field}: ")) from None
    for joint in arm.joints:
        if params.joint_frictionloss is not None:
            joint.frictionloss = params.joint_frictionloss
        joint.damping = [params.joint_damping, 0.0, 0.0]  # linear term only
        if params.torque_limit_scale != 1.0:  # published limits [UR-SPEC] scaled down
            joint.actfrcrange = params.torque_limit_scale * joint.actfrcrange
    if params.gravity_compensation:
        for body in arms.moving_bodies(arm):
            body.gravcomp = 1.0
    return arm


def _cylinder_inertia(mass: float, radius: float, length: float) -> list[float]:
    """Diagonal inertia [kg m^2] of a solid cylinder about its centre, axis along z."""
    perp = mass * (3.0 * radius**2 + length**2) / 12.0
    return [perp, perp, mass * radius**2 / 2.0]


def _spring_site_offsets(r: float) -> list[tuple[str, np.ndarray]]:
    eye = np.eye(3)
    return [
        (axis, (1.0 if axis[0] == "+" else -1.0) * r * eye["xyz".index(axis[1])])
        for axis in SPRING_AXES
    ]


def _add_load(spec: mujoco.MjSpec, params: SceneParams) -> None:
    tool = spec.site("leader/tool")
    load = tool.parent.add_body(name="load", pos=list(tool.pos), quat=list(tool.quat))
    load.mass = params.load_mass
    load.ipos = [0, 0, params.load_length / 2.0]
    load.inertia = _cylinder_inertia(params.load_mass, params.load_radius, params.load_length)
    load.explicitinertial = True
    if params.gravity_compensation:
        estimate = (
            params.load_mass if params.load_mass_estimate is None else params.load_mass_estimate
        )
        load.gravcomp = estimate / params.load_mass
    load.add_geom(
        name="load_bar",
        type=mujoco.mjtGeom.mjGEOM_CYLINDER,
        size=[params.load_radius, params.load_length / 2.0, 0],
        pos=[0, 0, params.load_length / 2.0],
        contype=0,
        conaffinity=0,
        density=0,
        rgba=[0.9, 0.6, 0.1, 1],
    )
    grasp = load.add_frame(pos=[0, 0, params.load_length], quat=list(QUAT_RX_PI))
    grasp.add_site(name="load/grasp", size=[0.012, 0, 0], rgba=[0.1, 0.8, 0.1, 1])
    grasp.add_site(name="load/spring_o", size=[0.004, 0, 0], group=4)
    for axis, offset in _spring_site_offsets(params.spring_radius):
        grasp.add_site(name=f"load/spring_{axis}", pos=offset, size=[0.004, 0, 0], group=4)


def _add_sensor(spec: mujoco.MjSpec, params: SceneParams) -> None:
    tool = spec.site("follower/tool")
    # Massless, joint-less: welded to the flange, so the force/torque sensor on it reads the
    # wrench the spring tendons apply (MUJOCO_NOTES).
    sensor = tool.parent.add_body(name="follower/sensor", pos=list(tool.pos), quat=list(tool.quat))
    sensor.add_site(name="follower/sensor_site", size=[0.012, 0, 0], rgba=[0.1, 0.3, 0.9, 1])
    sensor.add_site(name="follower/spring_o", size=[0.004, 0, 0], group=4)
    for axis, offset in _spring_site_offsets(params.spring_radius):
        sensor.add_site(name=f"follower/spring_{axis}", pos=offset, size=[0.004, 0, 0], group=4)
    for axis, kind in (
        ("force", mujoco.mjtSensor.mjSENS_FORCE),
        ("torque", mujoco.mjtSensor.mjSENS_TORQUE),
    ):
        spec.add_sensor(
            name=f"sensor_{axis}",
            type=kind,
            objtype=mujoco.mjtObj.mjOBJ_SITE,
            objname="follower/sensor_site",
        )
    pairs = [("o", params.spring_k_centre)] + [(a, params.spring_k_offset) for a in SPRING_AXES]
    for suffix, stiffness in pairs:
        tendon = spec.add_tendon(name=f"spring_{suffix}", stiffness=stiffness, springlength=[0, 0])
        tendon.wrap_site(f"load/spring_{suffix}")
        tendon.wrap_site(f"follower/spring_{suffix}")


def _compose(params: SceneParams) -> mujoco.MjSpec:
    spec = mujoco.MjSpec.from_file(str(paths.MODELS_DIR / "scene.xml"))
    spec.option.timestep = params.timestep
    spec.option.integrator = INTEGRATORS[params.integrator]
    spec.option.gravity = [0.0, 0.0, -params.gravity]
    leader_class, follower_class = params.arm_classes
    spec.copy_during_attach = True  # attach deep copies (one arm class may serve both)
    leader_frame = spec.worldbody.add_frame(pos=[0, 0, 0])
    follower_frame = spec.worldbody.add_frame(
        pos=[params.distance, 0, 0],
        quat=[0.0, 0.0, 0.0, 1.0],  # 180 deg about z
    )
    spec.attach(_arm_spec(params, leader_class, "model.leader_arm"), frame=leader_frame,
                prefix="leader/")  # fmt: skip
    spec.attach(_arm_spec(params, follower_class, "model.follower_arm"), frame=follower_frame,
                prefix="follower/")  # fmt: skip
    _add_load(spec, params)
    _add_sensor(spec, params)
    return spec


def _arm_handles(model: mujoco.MjModel, name: str) -> ArmHandles:
    joints = [model.joint(f"{name}/{j}") for j in ARM_JOINTS]
    actuators = [model.actuator(f"{name}/{j}") for j in ARM_JOINTS]
    return ArmHandles(
        name=name,
        qpos_adr=np.array([j.qposadr[0] for j in joints]),
        dof_adr=np.array([j.dofadr[0] for j in joints]),
        actuator_ids=np.array([a.id for a in actuators]),
        ctrl_adr=np.array([model.actuator_ctrladr[a.id] for a in actuators]),
        body_ids=np.array([model.body(f"{name}/{b}").id for b in ARM_BODIES]),
        tool_site=model.site(f"{name}/tool").id,
        torque_limit=np.array([model.jnt_actfrcrange[j.id][1] for j in joints]),
    )


def _home_pose(model: mujoco.MjModel, params: SceneParams) -> np.ndarray:
    """Home qpos: leader flange at (x_1, 0, 0.40) pointing +x, follower tool on the grasp.

    The gap D - L between the two flanges is shared in proportion to the arms' home reach
    (x_1 = (D - L) r_1 / (r_1 + r_2); (D - L)/2 for a like pair). Both arms are solved by IK from
    their class's home guess; the leader keeps its guess's orientation.
    """
    leader, follower = _arm_handles(model, "leader"), _arm_handles(model, "follower")
    leader_class, follower_class = params.arm_classes
    data = mujoco.MjData(model)
    data.qpos[leader.qpos_adr] = leader_class.q_home_guess
    data.qpos[follower.qpos_adr] = follower_class.q_home_guess
    mujoco.mj_kinematics(model, data)
    R_W1_guess = data.site_xmat[leader.tool_site].reshape(3, 3).copy()
    r_1, r_2 = leader_class.home_reach, follower_class.home_reach
    if r_1 == r_2:  # like pair: the symmetric split, bit for bit as before arm classes
        x_leader = (params.distance - params.load_length) / 2.0
    else:
        x_leader = (params.distance - params.load_length) * r_1 / (r_1 + r_2)
    p_W1 = np.array([x_leader, 0.0, HOME_HEIGHT])
    if not solve_site_pose(
        model, data, leader.tool_site, leader.qpos_adr, leader.dof_adr, p_W1, R_W1_guess
    ):
        raise SceneError(
            "model.base_distance",
            f"the leader cannot reach its home flange position {p_W1.round(3).tolist()} m "
            f"(base_distance {params.distance} m, load_length {params.load_length} m)",
        )
    grasp = model.site("load/grasp").id
    mujoco.mj_kinematics(model, data)
    p_WG = data.site_xpos[grasp].copy()
    R_WG = data.site_xmat[grasp].reshape(3, 3).copy()
    if not solve_site_pose(
        model, data, follower.tool_site, follower.qpos_adr, follower.dof_adr, p_WG, R_WG
    ):
        raise SceneError(
            "model.base_distance",
            f"the follower cannot reach the load's grasp frame at {p_WG.round(3).tolist()} m "
            f"(base_distance {params.distance} m, load_length {params.load_length} m)",
        )
    return data.qpos.copy()


def _fmt(values: object) -> str:
    """Shortest round-trip text of floats (repr), so the XML carries every bit."""
    return " ".join(repr(float(v)) for v in np.atleast_1d(np.asarray(values, dtype=float)))


def _exact_xml(spec: mujoco.MjSpec, params: SceneParams) -> ET.Element:
    """The spec as MJCF, with every value this module computes written at full precision.

    MuJoCo's XML writer keeps 6 significant digits: enough for the published arm parameters
    (none has more), not for computed ones (spring stiffnesses and site offsets, the load's
    inertia, gravity-compensation ratio, frame offsets, the home keyframe). Writing those with
    repr() makes the saved model.xml compile to exactly the model that runs.
    """
    root = ET.fromstring(spec.to_xml())
    option = root.find("option")
    assert option is not None
    option.set("timestep", _fmt(params.timestep))
    option.set("gravity", _fmt([0.0, 0.0, -params.gravity]))
    if params.torque_limit_scale != 1.0:
        for joint in root.iter("joint"):
            if joint.get("name"):
                joint.set("actuatorfrcrange", _fmt(spec.joint(joint.get("name")).actfrcrange))
    for joint in root.iter("joint"):  # scenario values (armature, damping, friction) in full
        name = joint.get("name")
        if name:
            js = spec.joint(name)
            joint.set("armature", _fmt(js.armature))
            joint.set("frictionloss", _fmt(js.frictionloss))
            if not np.any(js.damping[1:]):  # the linear term only (scene.py sets no other)
                joint.set("damping", _fmt(js.damping[0]))
    for tendon in root.iter("spatial"):
        tendon.set("stiffness", _fmt(spec.tendon(tendon.get("name")).stiffness))
    for site in root.iter("site"):
        name = site.get("name", "")
        if "spring_" in name and not name.endswith("spring_o"):
            site.set("pos", _fmt(spec.site(name).pos))
    worldbody = root.find("worldbody")
    assert worldbody is not None
    for body in root.iter("body"):
        if body.get("name") == "load":
            load = spec.body("load")
            body.set("gravcomp", _fmt(load.gravcomp))
            inertial = body.find("inertial")
            assert inertial is not None
            inertial.set("pos", _fmt(load.ipos))
            inertial.set("mass", _fmt(load.mass))
            inertial.set("diaginertia", _fmt(load.inertia))
            for geom in body.iter("geom"):
                geom.set("size", _fmt([params.load_radius, params.load_length / 2.0]))
                geom.set("pos", _fmt([0.0, 0.0, params.load_length / 2.0]))
            grasp_frame = body.find("frame")
            assert grasp_frame is not None
            grasp_frame.set("pos", _fmt([0.0, 0.0, params.load_length]))
    for frame in worldbody.findall("frame"):
        if frame.find(".//body[@name='follower/shoulder_link']") is not None:
            frame.set("pos", _fmt([params.distance, 0.0, 0.0]))
    return root


def build_scene(params: SceneParams | None = None) -> Scene:
    """Compile the dual-arm scene for ``params`` and solve its ``home`` keyframe.

    The model is compiled from the MJCF text that `Scene.xml` holds (and the runner saves as
    model.xml), so that file reproduces the run's model exactly. Raises SceneError when a home
    pose cannot be reached.
    """
    params = SceneParams() if params is None else params
    root = _exact_xml(_compose(params), params)
    model = mujoco.MjModel.from_xml_string(ET.tostring(root, encoding="unicode"))
    q_home = _home_pose(model, params)
    keyframe = ET.SubElement(root, "keyframe")
    ET.SubElement(keyframe, "key", name="home", qpos=_fmt(q_home))
    ET.indent(root)
    xml = ET.tostring(root, encoding="unicode")
    model = mujoco.MjModel.from_xml_string(xml)
    leader, follower = _arm_handles(model, "leader"), _arm_handles(model, "follower")
    force_id, torque_id = model.sensor("sensor_force").id, model.sensor("sensor_torque").id
    return Scene(
        params=params,
        model=model,
        xml=xml,
        leader=leader,
        follower=follower,
        load_body=model.body("load").id,
        grasp_site=model.site("load/grasp").id,
        sensor_site=model.site("follower/sensor_site").id,
        force_sensor_adr=int(model.sensor_adr[force_id]),
        torque_sensor_adr=int(model.sensor_adr[torque_id]),
        spring_tendons=np.array([model.tendon(f"spring_{s}").id for s in ("o", *SPRING_AXES)]),
        q_home=q_home,
    )
