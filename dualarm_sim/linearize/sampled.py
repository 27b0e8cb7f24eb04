"""The sampled-mode period map: the sensor chain, the law's Jacobians, the delay queue, the
augmented per-period matrix and the nonlinear period map it is checked against (package
docstring, "sampled")."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import mujoco
import numpy as np

from dualarm_sim.build import RunSetup
from dualarm_sim.controllers.execution import SampledStepper
from dualarm_sim.linearize.jacobians import FD_EPS, FD_EPS_INPUT
from dualarm_sim.linearize.state import _qpos_diff, _state_spec, _tangent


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
        sensor = getattr(setup.stepper, "sensor", None)
        if sensor is None:
            return cls(np.zeros((0, 0)), np.zeros((0, 6)), np.zeros((6, 0)), np.eye(6))
        a, b, c, d = sensor.params.state_space()
        eye = np.eye(6)
        p = sensor.params
        return cls(
            np.kron(eye, a), np.kron(eye, b), np.kron(eye, c), np.kron(eye, d),
            noise=bool(p.noise_N or p.noise_Nm),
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
    L = -(-delay // period)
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


def sampled_period_step(
    setup: RunSetup,
    data: mujoco.MjData,
    s: np.ndarray,
    queue: Sequence[np.ndarray],
    chain: SensorChain,
) -> tuple[np.ndarray, list[np.ndarray]]:
    """Advance ``data`` in place over one control period of the sampled loop (no callback
    may be installed): sample the law through the chain (state ``s``), apply the queued
    ctrl vectors ``queue`` = [u_{j-L}, ..., u_{j-1}] on the schedule of `SampledStepper`,
    integrate P steps. Returns (s', queue')."""
    model = setup.scene.model
    assert isinstance(setup.stepper, SampledStepper)  # only sampled loops have a period map
    P, D = setup.stepper.period_steps, setup.stepper.delay_steps
    _, src = _queue_layout(P, D)
    u_new, F_s = _law_ctrl(setup, data, lambda F: chain.C @ s + chain.D @ F)
    E = [*queue, u_new]
    for i in range(P):
        data.ctrl[:] = E[src[i]]
        mujoco.mj_step(model, data)
    return chain.A @ s + chain.B @ F_s, E[1:]


def sampled_period_map(
    setup: RunSetup, base: mujoco.MjData, chain: SensorChain
) -> Callable[[np.ndarray], np.ndarray]:
    """The nonlinear augmented period map z -> z' about the rest state ``base`` (z = [dx
    (tangent dq, dqd, dact), ds, du_{j-L}, ..., du_{j-1}], deviations from the rest values)."""
    model = setup.scene.model
    nv, na, nu = model.nv, model.na, model.nu
    nx, ns = 2 * nv + na, chain.dim
    assert isinstance(setup.stepper, SampledStepper)  # only sampled loops have a period map
    L, _ = _queue_layout(setup.stepper.period_steps, setup.stepper.delay_steps)
    spec = _state_spec()
    state = np.empty(mujoco.mj_stateSize(model, spec))
    mujoco.mj_getState(model, base, state, spec)
    u0, q0 = base.ctrl.copy(), base.qpos.copy()
    d = mujoco.MjData(model)
    mujoco.mj_setState(model, d, state, spec)
    s0 = chain.rest(_law_ctrl(setup, d)[1])

    def f(z: np.ndarray) -> np.ndarray:
        mujoco.mj_setState(model, d, state, spec)
        mujoco.mj_integratePos(model, d.qpos, z[:nv], 1.0)
        d.qvel[:] += z[nv : 2 * nv]
        d.act[:] += z[2 * nv : nx]
        queue = [u0 + z[nx + ns + a * nu : nx + ns + (a + 1) * nu] for a in range(L)]
        s, queue = sampled_period_step(setup, d, s0 + z[nx : nx + ns], queue, chain)
        out = [_qpos_diff(model, q0, d.qpos), d.qvel.copy(), d.act.copy(), s - s0]
        return np.concatenate(out + [u - u0 for u in queue])

    return f


def _fd_of_map(f: Callable[[np.ndarray], np.ndarray], eps: np.ndarray) -> np.ndarray:
    """Central FD of ``f`` at 0 with one step per coordinate, ``eps`` (n,)."""
    n = eps.size
    M = np.empty((n, n))
    for i in range(n):
        e = np.zeros(n)
        e[i] = eps[i]
        M[:, i] = (f(e) - f(-e)) / (2 * eps[i])
    return M
