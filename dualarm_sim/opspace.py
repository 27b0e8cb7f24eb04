"""Operational-space model of one arm, computed from MuJoCo (THEORY section 2, paper (4.9)).

Joint space (paper (4.2)):   M(q) qdd + C(q, qd) qd + g(q) = tau + J^T F
Operational space (4.9):     Lambda xdd + mu xdot + p = J^-T tau + F
    Lambda = J^-T M J^-1                       (paper D(x))
    mu     = J^-T (C - M J^-1 Jdot) J^-1       (paper H(x, xdot); errata: the paper's (4.5)
                                               writes Jdot^-1 for d/dt(J^-1) = -J^-1 Jdot J^-1)
    p      = J^-T g                            (paper G(x))

``J`` is the 6x6 geometric Jacobian of the arm's ``tool`` site (translational rows first, world
frame) restricted to the arm's own six dofs. The two arms are separate kinematic trees, so the
model's mass matrix is block diagonal and each arm's ``M`` is its 6x6 block; the load belongs
to the leader's tree (THEORY section 1).

``C`` is built from Christoffel symbols of ``M`` (finite differences in q), the form for which
``Mdot - 2C`` and therefore ``Lambda_dot/2 - mu`` are skew-symmetric: the property the proof
needs in place of the paper's (4.40). MuJoCo's bias force ``C qd`` agrees with it.

Every function expects ``data``'s position-dependent quantities (kinematics, com positions,
composite inertia: e.g. ``mj_fwdPosition``) to be current; those needing velocities
(``Jdot``, ``C``) also expect ``mj_comVel`` (e.g. ``mj_fwdVelocity``).
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from dualarm_sim.kinematics import site_jacobian
from dualarm_sim.scene import ArmHandles

# Smallest singular value of J below which the operational-space model is refused. J's
# singular values have units of m/rad (translation) or 1 (rotation); at home they are ~0.14.
SIGMA_MIN_SINGULAR: float = 1e-2


class SingularityError(RuntimeError):
    """The arm's Jacobian is too close to singular for J^-1 to mean anything."""

    def __init__(self, arm: str, sigma_min: float) -> None:
        super().__init__(
            f"{arm} arm is near a singularity: smallest singular value of J is {sigma_min:.3g} "
            f"(< {SIGMA_MIN_SINGULAR}); the operational-space model needs J invertible"
        )
        self.arm = arm
        self.sigma_min = sigma_min


@dataclass(frozen=True)
class OperationalSpace:
    """One arm's operational-space model at one state. Shapes (6, 6) or (6,).

    J [m/rad | -], Jdot [m/(rad s) | 1/s], M [kg m^2], g [N m] (exact gravity torque),
    Lambda [kg | kg m^2] (mixed units per block), p = J^-T g [N | N m],
    C [kg m^2/s] and mu = J^-T (C - M J^-1 Jdot) J^-1 (None unless requested: costs 12 M
    evaluations), sigma_min = smallest singular value of J.
    """

    J: np.ndarray
    Jdot: np.ndarray
    M: np.ndarray
    g: np.ndarray
    Lambda: np.ndarray
    p: np.ndarray
    sigma_min: float
    C: np.ndarray | None = None
    mu: np.ndarray | None = None


def arm_jacobian(model: mujoco.MjModel, data: mujoco.MjData, arm: ArmHandles) -> np.ndarray:
    """J: 6x6 geometric Jacobian of the arm's tool site over its own dofs."""
    return site_jacobian(model, data, arm.tool_site)[:, arm.dof_adr]


def arm_jacobian_dot(model: mujoco.MjModel, data: mujoco.MjData, arm: ArmHandles) -> np.ndarray:
    """Jdot: time derivative of J (mj_jacDot at the tool site), shape (6, 6)."""
    jac = np.empty((6, model.nv))
    point = data.site_xpos[arm.tool_site]
    body = model.site_bodyid[arm.tool_site]
    mujoco.mj_jacDot(model, data, jac[:3], jac[3:], point, body)
    return jac[:, arm.dof_adr]


def mass_matrix(model: mujoco.MjModel, data: mujoco.MjData) -> np.ndarray:
    """Full joint-space inertia matrix M (nv, nv) [kg m^2], from the factorised CRB."""
    M = np.empty((model.nv, model.nv))
    mujoco.mj_fullM(model, data, M)
    return M


def arm_mass_matrix(model: mujoco.MjModel, data: mujoco.MjData, arm: ArmHandles) -> np.ndarray:
    """M: the arm's 6x6 block of the joint-space inertia matrix [kg m^2]."""
    return mass_matrix(model, data)[np.ix_(arm.dof_adr, arm.dof_adr)]


def gravity_torque(
    model: mujoco.MjModel,
    data: mujoco.MjData,
    arm: ArmHandles,
    *,
    scratch: mujoco.MjData | None = None,
) -> np.ndarray:
    """g(q): exact generalised gravity force on the arm's joints [N m], shape (6,).

    The bias force at zero velocity, computed on a scratch MjData so ``data`` is untouched
    (and no control callback runs).
    """
    scratch = mujoco.MjData(model) if scratch is None else scratch
    scratch.qpos[:] = data.qpos
    scratch.qvel[:] = 0.0
    mujoco.mj_kinematics(model, scratch)
    mujoco.mj_comPos(model, scratch)
    mujoco.mj_comVel(model, scratch)
    bias = np.empty(model.nv)
    mujoco.mj_rne(model, scratch, 0, bias)
    return bias[arm.dof_adr]


def coriolis_matrix(
    model: mujoco.MjModel, data: mujoco.MjData, arm: ArmHandles, *, eps: float = 1e-6
) -> np.ndarray:
    """C(q, qd) from Christoffel symbols of the arm's M [kg m^2/s], shape (6, 6).

    C_ij = sum_k 1/2 (dM_ij/dq_k + dM_ik/dq_j - dM_jk/dq_i) qd_k, with dM/dq by central
    differences (step ``eps`` [rad], truncation error O(eps^2)).
    """
    scratch = mujoco.MjData(model)
    dM = np.empty((6, 6, 6))  # dM[:, :, k] = dM/dq_k
    for k, adr in enumerate(arm.qpos_adr):
        blocks = []
        for sign in (1.0, -1.0):
            scratch.qpos[:] = data.qpos
            scratch.qpos[adr] += sign * eps
            mujoco.mj_kinematics(model, scratch)
            mujoco.mj_comPos(model, scratch)
            mujoco.mj_crb(model, scratch)
            blocks.append(arm_mass_matrix(model, scratch, arm))
        dM[:, :, k] = (blocks[0] - blocks[1]) / (2.0 * eps)
    qd = data.qvel[arm.dof_adr]
    # C_ij = sum_k Gamma_ijk qd_k,  Gamma_ijk = 1/2 (dM_ij/dq_k + dM_ik/dq_j - dM_jk/dq_i)
    return 0.5 * (
        np.einsum("ijk,k->ij", dM, qd)
        + np.einsum("ikj,k->ij", dM, qd)
        - np.einsum("jki,k->ij", dM, qd)
    )


def operational_space(
    model: mujoco.MjModel,
    data: mujoco.MjData,
    arm: ArmHandles,
    *,
    with_coriolis: bool = False,
    scratch: mujoco.MjData | None = None,
) -> OperationalSpace:
    """The arm's operational-space model at data's state (THEORY section 2).

    Raises SingularityError (naming the arm and the singular value) when the smallest
    singular value of J is below ``SIGMA_MIN_SINGULAR``.
    """
    J = arm_jacobian(model, data, arm)
    sigma_min = float(np.linalg.svd(J, compute_uv=False)[-1])
    if sigma_min < SIGMA_MIN_SINGULAR:
        raise SingularityError(arm.name, sigma_min)
    J_inv = np.linalg.inv(J)
    M = arm_mass_matrix(model, data, arm)
    g = gravity_torque(model, data, arm, scratch=scratch)
    Lambda = J_inv.T @ M @ J_inv
    Jdot = arm_jacobian_dot(model, data, arm)
    C = mu = None
    if with_coriolis:
        C = coriolis_matrix(model, data, arm)
        mu = J_inv.T @ (C - M @ J_inv @ Jdot) @ J_inv
    return OperationalSpace(
        J=J, Jdot=Jdot, M=M, g=g, Lambda=Lambda, p=J_inv.T @ g, sigma_min=sigma_min, C=C, mu=mu
    )
