"""The state vector's conventions (mjd_transitionFD's: ``[dq (nv, tangent), dqd (nv), act
(na)]``), its labels, and the tool Jacobian at a configuration."""

from __future__ import annotations

import mujoco
import numpy as np

from dualarm_sim.build import RunSetup
from dualarm_sim.controllers.measure import jacobians


def _tangent(model: mujoco.MjModel, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
    out = q.copy()
    mujoco.mj_integratePos(model, out, dq, 1.0)
    return out


def _qpos_diff(model: mujoco.MjModel, q_ref: np.ndarray, q: np.ndarray) -> np.ndarray:
    out = np.empty(model.nv)
    mujoco.mj_differentiatePos(model, out, 1.0, q_ref, q)
    return out


def _state_spec() -> int:
    return int(mujoco.mjtState.mjSTATE_INTEGRATION) | int(mujoco.mjtState.mjSTATE_WARMSTART)


def _dof_names(model: mujoco.MjModel) -> list[str]:
    return [model.joint(int(model.dof_jntid[i])).name for i in range(model.nv)]


def _state_labels(model: mujoco.MjModel, sensor: int, queue: int) -> tuple[str, ...]:
    names = _dof_names(model)
    labels = [f"dq:{n}" for n in names] + [f"dqd:{n}" for n in names]
    labels += [f"act:{i}" for i in range(model.na)]
    per = sensor // 6
    for c in ("Fx", "Fy", "Fz", "Tx", "Ty", "Tz")[: 6 if sensor else 0]:
        labels += [f"sensor:{c}[n-{k + 1}]" for k in range(per)]
    for k in range(queue):
        labels += [f"u[{k - queue}]:{model.actuator(i).name}" for i in range(model.nu)]
    return tuple(labels)


def _tool_jacobian(setup: RunSetup, q: np.ndarray) -> np.ndarray:
    model, scene = setup.scene.model, setup.scene
    d = mujoco.MjData(model)
    d.qpos[:] = q
    mujoco.mj_kinematics(model, d)
    mujoco.mj_comPos(model, d)
    return jacobians(model, d, scene).reshape(12, model.nv)  # leader rows, then follower
