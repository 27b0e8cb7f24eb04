"""The one place that reads the arms' tool frames, Jacobians, the load's grasp frame and the
sensed wrench out of mjData, for one state (`measure`, `frames`, `jacobians`) or into block
buffers (`frames_into`). The laws, the energy monitor, the verdict, the build step,
linearize and the environment all read them through here, on either backend.

Every reader needs position kinematics of ``data`` (mj_kinematics, mj_fwdPosition, or inside
the step); the Jacobians also need mj_comPos (mj_fwdPosition does both).
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from dualarm_sim.controllers.laws import spring_wrench
from dualarm_sim.scene import Scene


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


@dataclass(frozen=True)
class Frames:
    """Tool frames of both arms, p (2, 3) [m] and R (2, 3, 3), and the load's grasp frame,
    p_G (3,) [m] and R_G (3, 3); world frame, copies (independent of the MjData)."""

    p: np.ndarray
    R: np.ndarray
    p_G: np.ndarray
    R_G: np.ndarray


def _sites(scene: Scene) -> list[int]:
    return [scene.leader.tool_site, scene.follower.tool_site]


def frames(data: mujoco.MjData, scene: Scene) -> Frames:
    """The tool and grasp frames of ``data`` (fancy indexing copies)."""
    sites = _sites(scene)
    return Frames(
        p=data.site_xpos[sites],
        R=data.site_xmat[sites].reshape(2, 3, 3),
        p_G=data.site_xpos[scene.grasp_site].copy(),
        R_G=data.site_xmat[scene.grasp_site].reshape(3, 3).copy(),
    )


def frames_into(
    data: mujoco.MjData,
    scene: Scene,
    p: np.ndarray,
    R: np.ndarray,
    p_G: np.ndarray,
    R_G: np.ndarray,
) -> None:
    """`frames` written into preallocated rows: p (2, 3), R (2, 3, 3), p_G (3,), R_G (3, 3)."""
    sites = _sites(scene)
    p[:] = data.site_xpos[sites]
    R[:] = data.site_xmat[sites].reshape(2, 3, 3)
    p_G[:] = data.site_xpos[scene.grasp_site]
    R_G[:] = data.site_xmat[scene.grasp_site].reshape(3, 3)


def jacobians(
    model: mujoco.MjModel, data: mujoco.MjData, scene: Scene, out: np.ndarray | None = None
) -> np.ndarray:
    """Tool Jacobians over all dofs, (2, 6, nv): rows [linear; angular] per arm (written into
    ``out`` if given)."""
    J = np.zeros((2, 6, model.nv)) if out is None else out
    for i, site in enumerate(_sites(scene)):
        mujoco.mj_jacSite(model, data, J[i, :3], J[i, 3:], site)
    return J


def measure(model: mujoco.MjModel, data: mujoco.MjData, scene: Scene) -> ArmsState:
    """Both arms' tool poses, twists, Jacobians and the sensor wrench of ``data``."""
    J = jacobians(model, data, scene)
    f = frames(data, scene)
    F_s = spring_wrench(f.p_G, f.R_G, f.p[1], f.R[1], scene.params.ks, scene.params.kr)
    qvel = data.qvel.copy()
    return ArmsState(p=f.p, R=f.R, xdot=J @ qvel, J=J, p_G=f.p_G, R_G=f.R_G, F_s=F_s, qvel=qvel)
