"""Controller plugin base: measure the state, apply a pure law, write ``data.ctrl``.

A controller is a callable ``controller(model, data) -> None`` that writes the arms' actuator
controls (joint torques [N m]); it can be installed as MuJoCo's control callback (continuous
mode, evaluated at every RK4 stage) or sampled and held by the runner. Its law is a pure
function of the measured state and the active setpoint (`law`), kept apart from the single
line that writes ``data.ctrl``.

Gravity compensation (the paper's G terms) is added by MuJoCo itself (``gravcomp`` routed
through the actuators, see scene.py), so the law's torque is ``tau = J^T W``; the joint's
``actuatorfrcrange`` clamps the total ``tau + g``, and `saturation` counts where it does.

Plugins subclass `Controller`, set ``name`` and implement ``law``; they register under the
``dualarm_sim.controllers`` entry-point group (see pyproject.toml).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import ClassVar

import mujoco
import numpy as np

from dualarm_sim.controllers.laws import spring_wrench
from dualarm_sim.controllers.references import References, Setpoint
from dualarm_sim.scene import Scene


@dataclass(frozen=True)
class Gains:
    """Controller gains. Per-axis gains have shape (3,) (world axes) or (6,) for kf.

    kp [N/m], kv [N s/m], kp_rot [N m/rad], kv_rot [N m s/rad]: PD gains of THEORY section 3.
    kf [-] (6,): follower force gain on the six wrench components (PF).
    follower_kv [N s/m], follower_kv_rot [N m s/rad]: optional follower damping (PF, default 0).
    joint_power_injection [N m s/rad]: testing only, adds +c*qd to every joint torque.
    """

    kp: np.ndarray
    kv: np.ndarray
    kp_rot: float
    kv_rot: float
    kf: np.ndarray
    follower_kv: float = 0.0
    follower_kv_rot: float = 0.0
    joint_power_injection: float = 0.0


@dataclass
class ArmsState:
    """Measured state of both arms; index 0 = leader, 1 = follower. Arrays may carry a leading
    batch axis (one row per state) when the monitor evaluates a block of states.

    p: tool positions [m] (2, 3). R: tool rotations (2, 3, 3). xdot: tool twists (2, 6).
    J: Jacobians over all dofs (2, 6, nv). p_G, R_G: load grasp frame. F_s: sensed wrench
    (load on follower) [N, N m] (6,). qvel: joint velocities [rad/s] (nv,).
    """

    p: np.ndarray
    R: np.ndarray
    xdot: np.ndarray
    J: np.ndarray
    p_G: np.ndarray
    R_G: np.ndarray
    F_s: np.ndarray
    qvel: np.ndarray


def measure(model: mujoco.MjModel, data: mujoco.MjData, scene: Scene) -> ArmsState:
    """Read both arms' tool poses, twists, Jacobians and the sensor wrench from ``data``.

    Needs position kinematics (mj_fwdPosition, or inside the control callback).
    """
    J = np.zeros((2, 6, model.nv))
    for i, arm in enumerate(scene.arms):
        mujoco.mj_jacSite(model, data, J[i, :3], J[i, 3:], arm.tool_site)
    sites = [scene.leader.tool_site, scene.follower.tool_site]
    p = data.site_xpos[sites]  # fancy indexing copies
    R = data.site_xmat[sites].reshape(2, 3, 3)
    p_G = data.site_xpos[scene.grasp_site].copy()
    R_G = data.site_xmat[scene.grasp_site].reshape(3, 3).copy()
    F_s = spring_wrench(p_G, R_G, p[1], R[1], scene.params.ks, scene.params.kr)
    qvel = data.qvel.copy()
    return ArmsState(p=p, R=R, xdot=J @ qvel, J=J, p_G=p_G, R_G=R_G, F_s=F_s, qvel=qvel)


@dataclass
class ControlOutput:
    """One evaluation of a controller.

    W: commanded tool wrenches (2, 6) [N, N m]. tau: joint torques written to ctrl (nv,) [N m]
    (excluding MuJoCo's gravity compensation). state: the measurement it acted on.
    """

    W: np.ndarray
    tau: np.ndarray
    state: ArmsState


class Controller:
    """Base class of controller plugins. Subclasses set ``name`` and implement ``law``."""

    name: ClassVar[str] = ""
    description: ClassVar[str] = ""
    #: which Lyapunov function of THEORY section 4 the energy monitor audits: "pp" or "pf".
    lyapunov: ClassVar[str] = "pp"
    #: True if `law` broadcasts over a leading batch axis of state and setpoint (the monitor
    #: then evaluates a block of states in one call; otherwise it loops over them).
    vectorised: ClassVar[bool] = False

    def __init__(self, scene: Scene, gains: Gains, references: References) -> None:
        self.scene = scene
        self.gains = gains
        self.references = references
        self.setpoint: Setpoint = references.at(0.0)
        #: carry ``setpoint`` along the references' load path at ``data.time`` (THEORY
        #: section 7); False pins it (linearize sets a fixed rest target).
        self.follow_path = references.path is not None
        self._ctrl_adr = np.concatenate([scene.leader.ctrl_adr, scene.follower.ctrl_adr])
        self._dof_adr = np.concatenate([scene.leader.dof_adr, scene.follower.dof_adr])

    def set_time(self, t: float) -> None:
        """Advance the reference schedule to time t [s] (called at step boundaries)."""
        self.setpoint = self.references.at(t)

    def law(self, state: ArmsState, setpoint: Setpoint) -> np.ndarray:
        """Commanded tool wrenches W (2, 6), a pure function of state and setpoint.

        With ``vectorised = True`` it must also accept arrays with a leading batch axis
        (state.p of shape (n, 2, 3), setpoint.p_1d of shape (n, 3), ...) and return (n, 2, 6).
        """
        raise NotImplementedError(f"controller {type(self).__name__} must implement law()")

    def evaluate(
        self,
        model: mujoco.MjModel,
        data: mujoco.MjData,
        setpoint: Setpoint | None = None,
        *,
        sensor: Callable[[np.ndarray], np.ndarray] | None = None,
    ) -> ControlOutput:
        """Measure, apply the law, map wrenches to joint torques tau = J^T W (+ injection).

        ``setpoint`` defaults to the active one, carried along the load path (if any) to
        ``data.time``, the time of the state being evaluated (each RK4 stage's; the monitor
        passes the setpoint it audits against).
        ``sensor`` maps the true sensed wrench F_s (6,) to the one the law sees (a stateful
        `SensorPipeline` in sampled mode, controllers/sensing.py); None = the true wrench.
        """
        state = measure(model, data, self.scene)
        if sensor is not None:
            state.F_s = sensor(state.F_s)
        if setpoint is None:
            setpoint = self.setpoint
            if self.follow_path:
                setpoint = self.references.moving(setpoint, data.time)
        W = self.law(state, setpoint)
        tau = np.einsum("aij,ai->j", state.J, W)
        if self.gains.joint_power_injection:
            tau += self.gains.joint_power_injection * state.qvel
        return ControlOutput(W=W, tau=tau, state=state)

    def write(self, data: mujoco.MjData, tau: np.ndarray) -> None:
        """The single write of the controller's output into ``data.ctrl``."""
        data.ctrl[self._ctrl_adr] = tau[self._dof_adr]

    def __call__(self, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        self.write(data, self.evaluate(model, data).tau)


def saturation(model: mujoco.MjModel, data: mujoco.MjData, scene: Scene) -> np.ndarray:
    """Per-joint saturation flags (nv,) bool: |ctrl + gravity compensation| > torque limit.

    Valid after the actuation stage (e.g. after mj_forward or inside mj_step's last forward).
    """
    flags = np.zeros(model.nv, dtype=bool)
    for arm in scene.arms:
        total = data.ctrl[arm.ctrl_adr] + data.qfrc_gravcomp[arm.dof_adr]
        flags[arm.dof_adr] = np.abs(total) > arm.torque_limit
    return flags
