"""The closed-loop rest state for the final setpoint: Newton on ``qacc(q) = 0`` from the IK
guess, with setpoint continuation from home as the fallback (package docstring, "Equilibrium")."""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from dualarm_sim.build import RunSetup
from dualarm_sim.controllers.base import saturation
from dualarm_sim.controllers.execution import control_callback
from dualarm_sim.controllers.measure import frames
from dualarm_sim.controllers.references import Setpoint
from dualarm_sim.kinematics import solve_site_pose
from dualarm_sim.linearize.results import Equilibrium
from dualarm_sim.linearize.state import _dof_names, _qpos_diff, _tangent, _tool_jacobian
from dualarm_sim.native.backend import CompiledStepper, write_setpoint
from dualarm_sim.rotation import rotation_vector

NEWTON_EPS = 1e-6  # [rad] central-difference step of d qacc / d q
NEWTON_STEP_TOL = 1e-10  # [rad] Newton converged when its last step is below this
NEWTON_MAX_STEP = 0.2  # [rad] cap on one Newton step (far from the equilibrium)
NEWTON_MAX_ITER = 25
# [rad] Newton gives up beyond this distance from its start (the IK guess is within ~1e-2 rad
# of any real equilibrium): far away it finds only singular rest points (PF with kp = 0 ends at
# a wrist singularity where J^T W = 0 although W != 0).
NEWTON_MAX_TRAVEL = 0.5
CONTINUATION_MIN_STEP = 1.0 / 1024  # smallest setpoint fraction per continuation stage
NULL_REL_TOL = 1e-8  # singular value of d qacc/d q below this * the largest: a neutral direction


def _ik_guess(setup: RunSetup) -> np.ndarray:
    """Home with the leader at its final target and the follower on the leader's grasp frame."""
    scene, model = setup.scene, setup.scene.model
    sp = setup.controller.references.final
    data = scene.make_data()
    solve_site_pose(
        model, data, scene.leader.tool_site, scene.leader.qpos_adr, scene.leader.dof_adr,
        sp.p_1d, sp.R_1d,
    )  # fmt: skip
    mujoco.mj_kinematics(model, data)
    grasp = frames(data, scene)
    p_G, R_G = grasp.p_G, grasp.R_G
    solve_site_pose(
        model, data, scene.follower.tool_site, scene.follower.qpos_adr, scene.follower.dof_adr,
        p_G, R_G,
    )  # fmt: skip
    return data.qpos.copy()


def _rotation_exp(w: np.ndarray) -> np.ndarray:
    """Rotation matrix of the rotation vector w [rad] (Rodrigues)."""
    theta = float(np.linalg.norm(w))
    K = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
    if theta < 1e-12:
        return np.eye(3) + K
    return np.eye(3) + math.sin(theta) / theta * K + (1 - math.cos(theta)) / theta**2 * K @ K


def _blend(sp0: Setpoint, sp1: Setpoint, lam: float) -> Setpoint:
    """The setpoint a fraction lam of the way from sp0 to sp1 (rotations geodesically)."""

    def rot(R0: np.ndarray, R1: np.ndarray) -> np.ndarray:
        return R0 @ _rotation_exp(lam * rotation_vector(R0.T @ R1))

    return Setpoint(
        p_1d=(1 - lam) * sp0.p_1d + lam * sp1.p_1d,
        R_1d=rot(sp0.R_1d, sp1.R_1d),
        p_2d=(1 - lam) * sp0.p_2d + lam * sp1.p_2d,
        R_2d=rot(sp0.R_2d, sp1.R_2d),
        F_d=(1 - lam) * sp0.F_d + lam * sp1.F_d,
    )


def _forward(setup: RunSetup, data: mujoco.MjData) -> None:
    """mj_forward with the law evaluated at ``data``'s state. A sampled compiled law holds its
    output between samples (plugin state), so its memory is forgotten first: the forward pass
    then samples afresh, and at rest the sample is the law's (queue and sensor chain primed
    with the rest values, so its sensor chain passes the true wrench)."""
    if isinstance(setup.stepper, CompiledStepper):
        setup.stepper.restart(data)
    mujoco.mj_forward(setup.scene.model, data)


@dataclass
class _Newton:
    q: np.ndarray
    residual: float
    iterations: int
    converged: bool
    last_step: float


def _newton(
    setup: RunSetup, data: mujoco.MjData, q: np.ndarray, act0: np.ndarray, *, tol: float,
    max_iter: int,
) -> _Newton:  # fmt: skip
    """Newton on qacc(q) = 0 at qvel = 0 for the controller's current setpoint (callback
    installed by the caller). Stops when the step is below ``tol`` [rad], after ``max_iter``
    steps, when the residual grows 100-fold (diverging) or beyond NEWTON_MAX_TRAVEL."""
    model = setup.scene.model
    nv = model.nv

    def qacc(x: np.ndarray) -> np.ndarray:
        data.qpos[:] = x
        data.qvel[:] = 0.0
        data.act[:] = act0
        _forward(setup, data)
        return data.qacc.copy()

    def jacobian(x: np.ndarray) -> np.ndarray:
        J = np.empty((nv, nv))
        for i in range(nv):
            e = np.zeros(nv)
            e[i] = NEWTON_EPS
            J[:, i] = (qacc(_tangent(model, x, e)) - qacc(_tangent(model, x, -e))) / (
                2 * NEWTON_EPS
            )
        return J

    q0 = q.copy()
    a = qacc(q)
    res0 = float(np.max(np.abs(a)))
    best = _Newton(q.copy(), res0, 0, False, math.inf)
    for it in range(1, max_iter + 1):
        step = -np.linalg.lstsq(jacobian(q), a, rcond=1e-12)[0]
        big = float(np.max(np.abs(step)))
        if big > NEWTON_MAX_STEP:
            step *= NEWTON_MAX_STEP / big
        q = _tangent(model, q, step)
        a = qacc(q)
        res, size = float(np.max(np.abs(a))), float(np.max(np.abs(step)))
        if res <= best.residual or size < tol:
            best = _Newton(q.copy(), res, it, size < tol, size)
        if size < tol:
            break
        if res > 100 * max(res0, 1e-6):
            break
        if np.max(np.abs(_qpos_diff(model, q0, q))) > NEWTON_MAX_TRAVEL:
            break
    best.iterations = it
    return best


def find_equilibrium(setup: RunSetup, q_start: np.ndarray | None = None) -> Equilibrium:
    """The closed-loop rest state for the final setpoint (package doc): Newton from the IK
    guess; if that fails, continuation from home along the setpoint (package doc).

    Leaves ``setup.controller.setpoint`` at the final setpoint; installs the controller as
    the control callback only inside.
    """
    model, ctl, scene = setup.scene.model, setup.controller, setup.scene
    final = ctl.references.final
    ctl.follow_path = False  # the rest target is fixed (the path's end)
    data = mujoco.MjData(model)
    act0 = setup.data.act.copy()
    q = _ik_guess(setup) if q_start is None else np.asarray(q_start, dtype=float).copy()
    stages, iterations = 0, 0

    def use(sp: Setpoint) -> None:  # the Python law reads ctl's; the compiled one data's
        ctl.setpoint = sp
        write_setpoint(model, data, sp)

    with control_callback(ctl):
        use(final)
        result = _newton(setup, data, q, act0, tol=NEWTON_STEP_TOL, max_iter=NEWTON_MAX_ITER)
        iterations += result.iterations
        if not result.converged:
            # Continuation: from home, where the zero-force setpoint at the home tool poses
            # is an equilibrium, move the setpoint to the final one in steps small enough
            # for Newton (a stiff sensor curves the zero-stretch manifold sharply).
            home = setup.home
            rest = Setpoint(home.p_1, home.R_1, home.p_2, home.R_2, np.zeros(6))
            q, lam, dlam = scene.q_home.copy(), 0.0, 0.25
            while lam < 1.0 and dlam >= CONTINUATION_MIN_STEP:
                target = min(1.0, lam + dlam)
                use(_blend(rest, final, target))
                trial = _newton(setup, data, q, act0, tol=1e-8, max_iter=8)
                iterations += trial.iterations
                if trial.converged:
                    q, lam, dlam, stages = trial.q, target, 2 * dlam, stages + 1
                else:
                    dlam /= 2
            use(final)
            result = _newton(setup, data, q, act0, tol=NEWTON_STEP_TOL, max_iter=NEWTON_MAX_ITER)
            iterations += result.iterations
            result.converged = result.converged and lam >= 1.0
        q = result.q
        data.qpos[:] = q
        data.qvel[:] = 0.0
        data.act[:] = act0
        J = np.empty((model.nv, model.nv))
        for i in range(model.nv):
            e = np.zeros(model.nv)
            e[i] = NEWTON_EPS
            cols = []
            for sign in (1.0, -1.0):
                data.qpos[:] = _tangent(model, q, sign * e)
                _forward(setup, data)
                cols.append(data.qacc.copy())
            J[:, i] = (cols[0] - cols[1]) / (2 * NEWTON_EPS)
        data.qpos[:] = q
        _forward(setup, data)
        sat = saturation(model, data, scene)
    names = _dof_names(model)
    sv = np.linalg.svd(J, compute_uv=False)
    null = int(np.sum(sv < NULL_REL_TOL * max(sv[0], 1e-300)))
    J_tool = _tool_jacobian(setup, q)
    sigma = min(
        float(np.linalg.svd(J_tool[6 * k : 6 * k + 6, arm.dof_adr], compute_uv=False)[-1])
        for k, arm in enumerate(scene.arms)
    )
    return Equilibrium(
        qpos=q,
        qacc_residual=result.residual,
        iterations=iterations,
        converged=result.converged,
        last_step=result.last_step,
        saturated=tuple(n for n, s in zip(names, sat, strict=True) if s),
        static_null_directions=null,
        sigma_min=sigma,
        continuation_stages=stages,
    )


def _rest_data(setup: RunSetup, q: np.ndarray) -> mujoco.MjData:
    model = setup.scene.model
    data = mujoco.MjData(model)
    data.qpos[:] = q
    data.qvel[:] = 0.0
    data.act[:] = setup.data.act
    write_setpoint(model, data, setup.controller.setpoint)
    with control_callback(setup.controller):
        _forward(setup, data)  # ctrl = the law at rest (continuous mode uses it)
    return data
