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
``dualarm_sim.controllers`` entry-point group (see pyproject.toml). The measured state
(`ArmsState`, `measure`) comes from controllers/measure.py, re-exported here.
"""

from __future__ import annotations

import abc
from collections.abc import Callable
from dataclasses import dataclass
from typing import ClassVar

import mujoco
import numpy as np

from dualarm_sim.controllers.measure import ArmsState, measure
from dualarm_sim.controllers.references import References, Setpoint
from dualarm_sim.scene import Scene

__all__ = ["ArmsState", "ControlOutput", "Controller", "Gains", "measure", "saturation"]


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
class ControlOutput:
    """One evaluation of a controller.

    W: commanded tool wrenches (2, 6) [N, N m]. tau: joint torques written to ctrl (nv,) [N m]
    (excluding MuJoCo's gravity compensation). state: the measurement it acted on.
    """

    W: np.ndarray
    tau: np.ndarray
    state: ArmsState


class Controller(abc.ABC):
    """Abstract base class of controller plugins. Subclasses set ``name`` and implement
    ``law`` (abstract: a subclass without it cannot be instantiated)."""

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

    @abc.abstractmethod
    def law(self, state: ArmsState, setpoint: Setpoint) -> np.ndarray:
        """Commanded tool wrenches W (2, 6), a pure function of state and setpoint.

        With ``vectorised = True`` it must also accept arrays with a leading batch axis
        (state.p of shape (n, 2, 3), setpoint.p_1d of shape (n, 3), ...) and return (n, 2, 6).
        """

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
    """Per-joint saturation flags (nv,) bool: |commanded + gravity compensation| > limit.

    The commanded torque is the arms' actuator force before the joint clamp: ctrl for the
    python backend's motors (gear 1), the law plugin's output on the compiled backend.
    Valid after the actuation stage (e.g. after mj_forward or inside mj_step's last forward).
    """
    flags = np.zeros(model.nv, dtype=bool)
    for arm in scene.arms:
        total = data.actuator_force[arm.actuator_ids] + data.qfrc_gravcomp[arm.dof_adr]
        flags[arm.dof_adr] = np.abs(total) > arm.torque_limit
    return flags
