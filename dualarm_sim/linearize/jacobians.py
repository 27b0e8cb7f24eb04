"""One-step Jacobians of ``mj_step`` at a state: our own central FD, and mjd_transitionFD."""

from __future__ import annotations

import mujoco
import numpy as np

from dualarm_sim.linearize.state import _qpos_diff, _state_spec

FD_EPS = 1e-6  # central-difference step of the state: rad (tangent), rad/s
# Central-difference step of inputs the map is (nearly) linear in: ctrl [N m] and the wrench
# the law sees [N, N m]. A step of 1e-6 there leaves round-off of ~2e-10 in B's position rows,
# which the law's gain (|K| ~ 2e3 for PF) amplifies to ~1e-7 in B K; 1e-3 leaves 2e-13, and
# truncation is nil (Euler: exactly linear; RK4: through M(q) of the stages, O(h^2)).
FD_EPS_INPUT = 1e-3


def step_jacobians_fd(
    model: mujoco.MjModel,
    base: mujoco.MjData,
    eps: float = FD_EPS,
    *,
    with_ctrl: bool = False,
    eps_u: float = FD_EPS_INPUT,
) -> tuple[np.ndarray, np.ndarray | None]:
    """Own central FD of one ``mj_step`` from ``base``'s state, mjd_transitionFD's convention.

    Runs whatever control callback is installed (the closed loop in continuous mode). Returns
    A (2nv+na)^2 and, with ``with_ctrl``, B (2nv+na, nu) (ctrl perturbed; use with no
    callback). qpos is perturbed in the tangent space (mj_integratePos) and the result
    differenced with mj_differentiatePos against the unperturbed next state.
    """
    nv, na, nu = model.nv, model.na, model.nu
    nx = 2 * nv + na
    spec = _state_spec()
    state = np.empty(mujoco.mj_stateSize(model, spec))
    mujoco.mj_getState(model, base, state, spec)
    d = mujoco.MjData(model)

    def step(dx: np.ndarray | None, du: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        mujoco.mj_setState(model, d, state, spec)
        if dx is not None:
            mujoco.mj_integratePos(model, d.qpos, dx[:nv], 1.0)
            d.qvel[:] += dx[nv : 2 * nv]
            d.act[:] += dx[2 * nv :]
        if du is not None:
            d.ctrl[:] += du
        mujoco.mj_step(model, d)
        return d.qpos.copy(), np.concatenate([d.qvel, d.act])

    q_ref, _ = step(None, None)

    def y(dx: np.ndarray | None, du: np.ndarray | None) -> np.ndarray:
        q, rest = step(dx, du)
        return np.concatenate([_qpos_diff(model, q_ref, q), rest])

    A = np.empty((nx, nx))
    for i in range(nx):
        e = np.zeros(nx)
        e[i] = eps
        A[:, i] = (y(e, None) - y(-e, None)) / (2 * eps)
    B = None
    if with_ctrl:
        B = np.empty((nx, nu))
        for i in range(nu):
            e = np.zeros(nu)
            e[i] = eps_u
            B[:, i] = (y(None, e) - y(None, -e)) / (2 * eps_u)
    return A, B


def _transition_fd(
    model: mujoco.MjModel,
    base: mujoco.MjData,
    eps: float,
    with_ctrl: bool,
    eps_u: float = FD_EPS_INPUT,
) -> tuple[np.ndarray, np.ndarray | None]:
    """mjd_transitionFD (centred) at ``base``'s state on a scratch MjData: A at ``eps`` and,
    with ``with_ctrl``, B at ``eps_u`` (a second call: one eps serves both otherwise)."""
    nx = 2 * model.nv + model.na
    A = np.zeros((nx, nx))
    d = mujoco.MjData(model)
    spec = _state_spec()
    state = np.empty(mujoco.mj_stateSize(model, spec))
    mujoco.mj_getState(model, base, state, spec)
    mujoco.mj_setState(model, d, state, spec)
    mujoco.mjd_transitionFD(model, d, eps, True, A, None, None, None)
    if not with_ctrl:
        return A, None
    B = np.zeros((nx, model.nu))
    mujoco.mj_setState(model, d, state, spec)
    mujoco.mjd_transitionFD(model, d, eps_u, True, None, B, None, None)
    return A, B


def _is_rk4(model: mujoco.MjModel) -> bool:
    return model.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4
