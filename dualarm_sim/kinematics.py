"""Site kinematics: world pose, geometric Jacobian, and an IK solve for a site pose."""

from __future__ import annotations

import mujoco
import numpy as np

from dualarm_sim.rotation import rotation_vector


def site_jacobian(model: mujoco.MjModel, data: mujoco.MjData, site: int) -> np.ndarray:
    """Geometric site Jacobian J_W [m/rad, -], shape (6, nv), translational rows first.

    Needs data's kinematics (mj_kinematics + mj_comPos, or mj_fwdPosition) to be current.
    """
    jac = np.empty((6, model.nv))
    mujoco.mj_jacSite(model, data, jac[:3], jac[3:], site)
    return jac


def solve_site_pose(
    model: mujoco.MjModel,
    data: mujoco.MjData,
    site: int,
    qpos_adr: np.ndarray,
    dof_adr: np.ndarray,
    p_target: np.ndarray,
    R_target: np.ndarray,
    *,
    tol: float = 1e-12,
    max_iter: int = 200,
) -> bool:
    """Move the joints ``qpos_adr`` so that the site's world pose equals the target.

    Damped Gauss-Newton on the 6-D pose error, starting from ``data.qpos``. Modifies
    ``data.qpos`` in place and leaves kinematics current. Returns True if the pose error
    (position [m] + rotation [rad]) fell below ``tol``.
    """
    for _ in range(max_iter):
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        err = np.concatenate(
            [
                p_target - data.site_xpos[site],
                rotation_vector(R_target @ data.site_xmat[site].reshape(3, 3).T),
            ]
        )
        if np.linalg.norm(err) < tol:
            return True
        J = site_jacobian(model, data, site)[:, dof_adr]
        damping = 1e-6 if np.linalg.norm(err) > 1e-6 else 0.0
        dq = J.T @ np.linalg.solve(J @ J.T + damping * np.eye(6), err)
        step = min(1.0, 0.3 / max(np.max(np.abs(dq)), 1e-300))  # at most 0.3 rad per iteration
        data.qpos[qpos_adr] += step * dq
    mujoco.mj_kinematics(model, data)
    mujoco.mj_comPos(model, data)
    return False
