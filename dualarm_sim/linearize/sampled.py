"""The sampled-mode period map: the sensor chain, the law's Jacobians, the delay queue, the
augmented per-period matrix and the nonlinear period map it is checked against (package
docstring, "sampled")."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import mujoco
import numpy as np

from dualarm_sim.build import RunSetup
from dualarm_sim.controllers.execution import SampledStepper, control_callback, queue_length
from dualarm_sim.linearize.jacobians import (
    FD_EPS,
    FD_EPS_INPUT,
    _is_rk4,
    _transition_fd,
    step_jacobians_fd,
)
from dualarm_sim.linearize.state import _qpos_diff, _state_spec, _tangent
from dualarm_sim.native.backend import CompiledStepper


@dataclass(frozen=True, eq=False)
class SensorChain:
    """The sampled sensor chain (controllers/sensing.py) as an LTI system on all six wrench
    components, in control samples: s' = A s + B F_s, seen = C s + D F_s (noise left out: the
    linearisation is of the mean loop). Identity (dim 0, D = I) when there is no chain."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    noise: bool = False

    @property
    def dim(self) -> int:
        return self.A.shape[0]

    @classmethod
    def of(cls, setup: RunSetup) -> SensorChain:
        params = getattr(setup.stepper, "sensor_params", None)
        if params is None:
            return cls(np.zeros((0, 0)), np.zeros((0, 6)), np.zeros((6, 0)), np.eye(6))
        a, b, c, d = params.state_space()
        eye = np.eye(6)
        return cls(
            np.kron(eye, a), np.kron(eye, b), np.kron(eye, c), np.kron(eye, d),
            noise=bool(params.noise_N or params.noise_Nm),
        )  # fmt: skip

    def rest(self, F_s: np.ndarray) -> np.ndarray:
        """The chain's state after resting at wrench F_s (every delayed sample = F_s)."""
        return np.repeat(F_s, self.dim // 6) if self.dim else np.zeros(0)


def _law_ctrl(
    setup: RunSetup, data: mujoco.MjData, seen: Callable[[np.ndarray], np.ndarray] | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """(ctrl vector the controller writes, true sensed wrench F_s) from ``data``'s state.

    ``seen`` maps the true wrench to the one the law sees (the sensor chain); None = true.
    """
    model = setup.scene.model
    mujoco.mj_fwdPosition(model, data)
    mujoco.mj_fwdVelocity(model, data)
    true: list[np.ndarray] = []

    def sensor(F_s: np.ndarray) -> np.ndarray:
        true.append(np.array(F_s, dtype=float))
        return true[0] if seen is None else seen(true[0])

    tau = setup.controller.evaluate(model, data, sensor=sensor).tau
    setup.controller.write(data, tau)
    return data.ctrl.copy(), true[0]


def law_jacobians(
    setup: RunSetup, base: mujoco.MjData, eps: float = FD_EPS, eps_w: float = FD_EPS_INPUT
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(K_x, K_w, H) of the sampled law at ``base``'s state, central FD:
    K_x = d ctrl / d x at a fixed seen wrench (nu, nx), K_w = d ctrl / d seen wrench (nu, 6),
    H = d F_s / d x (6, nx) the true sensed wrench."""
    model = setup.scene.model
    nv, na = model.nv, model.na
    nx = 2 * nv + na
    d = mujoco.MjData(model)
    mujoco.mj_copyData(d, model, base)
    q0, v0, a0 = base.qpos.copy(), base.qvel.copy(), base.act.copy()
    _, F0 = _law_ctrl(setup, d)

    def at(dx: np.ndarray, dw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        d.qpos[:] = _tangent(model, q0, dx[:nv])
        d.qvel[:] = v0 + dx[nv : 2 * nv]
        d.act[:] = a0 + dx[2 * nv :]
        return _law_ctrl(setup, d, lambda _F: F0 + dw)

    K_x, H = np.empty((model.nu, nx)), np.empty((6, nx))
    zero6, zerox = np.zeros(6), np.zeros(nx)
    for i in range(nx):
        e = np.zeros(nx)
        e[i] = eps
        (up, Fp), (um, Fm) = at(e, zero6), at(-e, zero6)
        K_x[:, i], H[:, i] = (up - um) / (2 * eps), (Fp - Fm) / (2 * eps)
    K_w = np.empty((model.nu, 6))
    for i in range(6):
        e = np.zeros(6)
        e[i] = eps_w
        K_w[:, i] = (at(zerox, e)[0] - at(zerox, -e)[0]) / (2 * eps_w)
    return K_x, K_w, H


def _queue_layout(period: int, delay: int) -> tuple[int, list[int]]:
    """(L, src) for one period: L = ceil(D/P) queued ctrl vectors; src[i] = index, in
    E = [u_{j-L}, ..., u_{j-1}, u_j (the new sample)], of the ctrl applied at step i."""
    L = queue_length(period, delay)
    r = delay % period
    if r == 0:
        return L, [0] * period
    return L, [0 if i < r else 1 for i in range(period)]


def sampled_period_matrix(
    A_s: np.ndarray,
    B_s: np.ndarray,
    K_x: np.ndarray,
    period: int,
    delay: int,
    *,
    K_w: np.ndarray | None = None,
    H: np.ndarray | None = None,
    chain: SensorChain | None = None,
) -> np.ndarray:
    """Augmented per-period matrix, state [x (nx), sensor chain s (ns), queue (L nu)].

    From the per-step (A_s, B_s) and the law's Jacobians. Without a chain, ``K_x`` is the
    total d ctrl / d x (the law sees the true wrench). With one, K_x is at a fixed seen
    wrench, K_w = d ctrl / d seen, H = d F_s / d x: the new sample is
    u = (K_x + K_w D H) x + K_w C s, and s' = A s + B H x.
    """
    nx, nu = B_s.shape
    L, src = _queue_layout(period, delay)
    ns = 0 if chain is None else chain.dim
    if chain is not None:
        assert K_w is not None and H is not None
        K_new_x = K_x + K_w @ chain.D @ H
        K_new_s = K_w @ chain.C
    else:
        K_new_x, K_new_s = K_x, np.zeros((nu, 0))
    G = [np.zeros((nx, nu)) for _ in range(L + 1)]
    power = np.eye(nx)  # A_s^(P-1-i), built from the last step backwards
    for i in reversed(range(period)):
        G[src[i]] += power @ B_s
        power = power @ A_s
    n = nx + ns + L * nu
    M = np.zeros((n, n))
    xs, ss = slice(0, nx), slice(nx, nx + ns)

    def qs(a: int) -> slice:
        return slice(nx + ns + a * nu, nx + ns + (a + 1) * nu)

    M[xs, xs] = power + G[L] @ K_new_x  # power = A_s^P
    M[xs, ss] = G[L] @ K_new_s
    if chain is not None and ns:
        M[ss, xs] = chain.B @ H
        M[ss, ss] = chain.A
    for a in range(L):
        M[xs, qs(a)] = G[a]
        if a + 1 < L:
            M[qs(a), qs(a + 1)] = np.eye(nu)
        else:
            M[qs(a), xs] = K_new_x
            M[qs(a), ss] = K_new_s
    return M


def semi_analytic_matrix(
    setup: RunSetup, base: mujoco.MjData, eps: float, eps_u: float
) -> np.ndarray:
    """`sampled_period_matrix` at ``base`` (python backend: its plant has ctrl inputs), from
    the per-step Jacobians (mjd_transitionFD; own FD for RK4) and `law_jacobians`."""
    model = setup.scene.model
    stepper = setup.stepper
    assert isinstance(stepper, SampledStepper)  # python and sampled
    chain = SensorChain.of(setup)
    K_x, K_w, H = law_jacobians(setup, base, eps, eps_u)
    if not chain.dim:
        K_x = K_x + K_w @ chain.D @ H  # the law sees the true wrench
    with control_callback(None):
        if _is_rk4(model):
            A_s, B_s = step_jacobians_fd(model, base, eps, with_ctrl=True, eps_u=eps_u)
        else:
            A_s, B_s = _transition_fd(model, base, eps, True, eps_u)
    assert B_s is not None  # with_ctrl: the input Jacobian is computed
    return sampled_period_matrix(
        A_s, B_s, K_x, stepper.period_steps, stepper.delay_steps, K_w=K_w, H=H,
        chain=chain if chain.dim else None,
    )  # fmt: skip


def sampled_period_map(
    setup: RunSetup, base: mujoco.MjData
) -> tuple[Callable[[np.ndarray], np.ndarray], np.ndarray]:
    """The nonlinear augmented period map z -> z' of the scenario's own digital controller
    (``setup.stepper``, either backend; no callback may be installed) about the rest state
    ``base``, and the rest memory m0 it is taken about. z = [dx (tangent dq, dqd, dact), dm]:
    deviations of the state and of the controller's memory (controllers/execution.py: the
    ctrl vectors on their way, then the sensor chain's state) from their rest values. The
    map sets both into an MjData before sample boundary k0 (the first with a full queue),
    calls the stepper for one period (P physics steps) and reads both back. m0 is the memory
    after k0 steps from ``base`` (the first sample primes queue and chain with the rest
    values, execution.py; the state stays at rest up to the equilibrium's residual)."""
    model = setup.scene.model
    stepper = setup.stepper
    if not isinstance(stepper, (SampledStepper, CompiledStepper)) or stepper.mode != "sampled":
        raise ValueError("only a sampled loop has a period map")
    P = stepper.period_steps
    k0 = P * (stepper.delay_steps // P + 1)  # the first boundary with a full queue
    spec = _state_spec()
    state = np.empty(mujoco.mj_stateSize(model, spec))
    mujoco.mj_getState(model, base, state, spec)
    q0 = base.qpos.copy()
    d = mujoco.MjData(model)
    mujoco.mj_setState(model, d, state, spec)
    stepper.restart(d)
    for k in range(k0):
        stepper.step(model, d, k)
    m0 = stepper.memory(d)

    def f(z: np.ndarray) -> np.ndarray:
        mujoco.mj_setState(model, d, state, spec)
        nv, na = model.nv, model.na
        mujoco.mj_integratePos(model, d.qpos, z[:nv], 1.0)
        d.qvel[:] += z[nv : 2 * nv]
        d.act[:] += z[2 * nv : 2 * nv + na]
        stepper.set_memory(d, k0, m0 + z[2 * nv + na :])
        for k in range(k0, k0 + P):
            stepper.step(model, d, k)
        out = [_qpos_diff(model, q0, d.qpos), d.qvel.copy(), d.act.copy()]
        return np.concatenate([*out, stepper.memory(d) - m0])

    return f, m0


def _fd_of_map(f: Callable[[np.ndarray], np.ndarray], eps: np.ndarray) -> np.ndarray:
    """Central FD of ``f`` at 0 with one step per coordinate, ``eps`` (n,)."""
    n = eps.size
    M = np.empty((n, n))
    for i in range(n):
        e = np.zeros(n)
        e[i] = eps[i]
        M[:, i] = (f(e) - f(-e)) / (2 * eps[i])
    return M
