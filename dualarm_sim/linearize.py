"""Closed-loop discrete-time linearisation at a scenario's equilibrium, and its stability verdict.

``dualarm linearize SCENARIO`` and `linearize` compute the Jacobian ``A`` of the closed-loop
map the runner actually iterates (one physics step in continuous mode, one control period in
sampled mode), its eigenvalues, the modes that matter and a verdict.

Equilibrium (`find_equilibrium`)
    Found, not simulated: Newton's method on ``qacc(q) = 0`` at ``qvel = 0`` with the
    controller installed as the control callback and the *final* setpoint (after every target
    and force step). ``d qacc / d q`` is a central finite difference (1e-6 rad in the tangent
    space, mj_integratePos); the step is a least-squares solve (on the equilibrium manifold of
    kp = 0 the minimum-norm step stays put), capped at 0.2 rad. Start: home with the leader
    moved by IK to its final target and the follower onto the leader's grasp frame (zero
    sensor stretch). Newton takes 1-5 iterations there (pp_squeeze: max|qacc| 60 -> 1.3 ->
    2e-2 -> 4e-7 -> 6e-12 rad/s^2), ~1-3 ms each. A stiff sensor curves the zero-stretch
    manifold so sharply that this can diverge (PF at ks >= 2.5e6 N/m: the first step from the
    guess raises the residual 80-fold); Newton then falls back to continuation: from home,
    where the zero-force setpoint at the home tool poses is an exact equilibrium, the setpoint
    is moved to the final one in fractions (0.25, doubled after a success, halved after a
    failure; PF at 3e6: 3 stages, 15 Newton iterations in all). Converged = the last Newton step
    < 1e-10 rad, within 0.5 rad of the start; "found" also asks for a regular configuration
    (sigma_min(J) >= SIGMA_MIN_SINGULAR): PF with kp = 0 has no equilibrium (nothing balances
    the follower's force on the leader) and unguarded Newton ends at a wrist singularity where
    J^T W = 0. The residual max|qacc| is reported (1e-12..1e-9 rad/s^2: round-off of the spring
    forces).
    Why not the final state of a run: a run must be long to settle (PF's slowest mode decays by
    1.5e-3 per ms), it never settles when the equilibrium is unstable — the case of interest —
    and an unstable run ends far away or at NaN.

Jacobian ``A`` (state ``dx = [dq (nv, tangent), dqd (nv), act (na)]``, mjd_transitionFD's)
    * continuous, Euler/implicitfast (method "transitionFD"): ``mjd_transitionFD(m, d, eps, 1,
      A, None, None, None)`` with the controller as control callback (`control_callback`,
      restored afterwards): the law sees the perturbed state, so ``A`` is the closed loop.
      Cross-check: our own central FD of ``mj_step`` (perturb qpos with mj_integratePos and
      qvel, step with the callback, difference with mj_differentiatePos against the unperturbed
      next state). Same difference quotient, so they agree to round-off: 2e-16 of max|A|.
    * continuous, RK4 (method "step-FD"): mjd_transitionFD refuses RK4, so our own FD of
      ``mj_step``; the callback runs at every stage, as in the run.
    * sampled (method "sampled-augmented": zero-order hold every P physics steps, output delay
      D steps): the map over one control period, from its start (before the sample), of the
      augmented state ``z = [dx, s, u_{j-L}, ..., u_{j-1}]``. ``L = ceil(D/P)`` ctrl vectors
      are still on their way: if D = n P they are the n queued outputs (u_{j-n} is applied for
      the whole period); otherwise u_{j-L} is still held for the first ``r = D mod P`` steps
      and u_{j-L+1} (the new sample when L = 1) takes over at step r. This is the minimal exact
      augmentation; augmenting per physics step gives the same eigenvalues plus zeros. ``s``
      is the sensor chain's state (controllers/sensing.py: first-order filter and sensor delay,
      clocked at the control rate, LTI by design; `SensorChain`); its noise is left out (the
      linearisation is of the mean loop). ``A`` is assembled exactly from the per-step
      Jacobians at the equilibrium (every step of a period starts from the same fixed point
      with the same held ctrl): ``(A_s, B_s)`` from mjd_transitionFD with no callback (own FD
      for RK4), and the law's Jacobians (central FD of `Controller.evaluate` with the wrench
      it sees pinned or perturbed): ``x' = A_s^P x + sum_i A_s^(P-1-i) B_s u_applied(i)``.
      Cross-check: central FD of the whole augmented period map, stepping the physics and
      re-evaluating the law (`sampled_period_map`): 2e-10 of max|A| (sampled_delay), 3e-12
      (realistic_sensor). `sampled_period_step` reproduces `SampledStepper` bit for bit
      (tests/test_linearize.py).
    FD steps: 1e-6 for states (rad, rad/s); 1e-3 N m for ctrl and 1e-3 N for the sensed wrench,
    inputs the map is (nearly) linear in, where 1e-6 would leave 2e-10 of round-off in B that
    the PF law's gain (~2e3) amplifies to 1e-7 in B K.

Verdict
    ``rho`` = spectral radius of ``A`` (per step, or per control period T = P h); also
    ``log(rho)/T`` [1/s]. The FD error: ``A`` is computed again at twice the steps; ``dA =
    A(eps) - A(2 eps)`` (1e-10..1e-9 of ||A||: round-off of the state over 2 eps; truncation
    ~eps^2 is far below) gives each eigenvalue's uncertainty, the larger of its first-order
    change ``|w_i^H dA v_i|`` (left/right eigenvectors, w_i^H v_i = 1) and the distance to the
    nearest eigenvalue of A(2 eps). "stable" if every ``|lambda_i| < 1 - tol_i``, "unstable" if
    some ``|lambda_i| > 1 + tol_i``, else "marginal", with ``tol_i = max(1e-9, 2 uncertainty_i)``.
    For simple eigenvalues near 1 the uncertainty is 1e-10..1e-9 and this is the plain
    ``rho`` vs 1 +- 1e-9 rule; it widens only for defective ones: a free, undamped direction
    (PF with kr = 0: the follower's rotation has neither stiffness nor damping) is a Jordan
    block at lambda = 1 that FD can only place within ~2e-9 of 1 (its uncertainty: ~1e-8).
    Modes inside their band are "neutral". All joints are actuated, so there are no rigid-body
    zero modes, but kp = 0 (a 3-D manifold of equilibria, common translation of both tools:
    three lambda = 1, measured within 4e-10) and kr = 0 under PF (free follower rotation) give
    them; the null space of ``d qacc / d q`` at the equilibrium (``static_null_directions``, 3
    in both cases) counts them independently.

Modes: per eigenvalue (one of each conjugate pair) the equivalent continuous eigenvalue
``s = log(lambda) / T``, frequency ``|Im s| / 2 pi`` [Hz] (a negative real lambda, the flip
instability of an explicit step on a too-stiff spring, sits at the Nyquist frequency 1/(2T)),
damping ratio ``-Re s/|s|``, the joints that dominate the eigenvector's ``dq`` part (share of
its squared norm, names like "follower/wrist_3") and the tool axes it moves (``|J dq|`` per
unit ``|dq|``: m/rad for x, y, z and rad/rad for rx, ry, rz, world axes). "slowest" = largest
``|lambda|`` below the stable band, "most dangerous" = largest ``|lambda|``. Checked against
motion: a 1e-7 perturbation along a mode, run through the real closed loop, has its modal
coordinate multiplied by lambda^N to 8e-8..4e-6 (continuous and sampled, with the flip mode).

Agreement with the simulated outcome (`simulate`; `agrees`: linearised "unstable" <=> the run
diverged). Every shipped scenario: stable, and its run completes. Euler at 1 ms, pp_hold's
kick, kr = ks/200: PP is linearly unstable above ks = 3.8824e6 N/m (flip mode -1.39 per step at
4e6, -2.74 at 5e6) and its runs diverge exactly there (4e6: at 18 ms; 3.8e6 completes). PF's
boundary is ks = 2.9192e6 and its runs diverge from 4e6, but at 3e6 and 3.5e6 the unstable loop
is caught by the wrist torque limits in a bounded oscillation: the run "completes" (no runaway
speed), saturating to its end. Sampled PP at 100 Hz alike: a 20 ms delay diverges (rho 1.157
per period), 10 ms oscillates against the limits (rho 1.11). A slow instability (sampled at
50 Hz: +1.67 /s; negative joint damping 2 N m s/rad: +1.44 /s) completes a 2-3 s run without
running away. These are real differences between "unstable equilibrium" and "runaway within
the run", not errors of either: `Simulated.outcome` names them ("saturated-oscillation",
"growing") and `agrees_outcome` counts them as lost, which agrees on every case above.

Runtime (2 cores at load ~2, 12 dof): setup_run 15-30 ms, Newton 2-25 ms, A at two FD steps
5-40 ms, the cross-check 0-30 ms: 45-75 ms per shipped scenario, best of 3.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from dualarm_sim.build import RunSetup, setup_run
from dualarm_sim.controllers.base import saturation
from dualarm_sim.controllers.execution import control_callback
from dualarm_sim.controllers.references import Setpoint
from dualarm_sim.kinematics import solve_site_pose
from dualarm_sim.opspace import SIGMA_MIN_SINGULAR
from dualarm_sim.rotation import rotation_vector
from dualarm_sim.scenario import Scenario, load_scenario

VERDICT_TOL = 1e-9  # |rho - 1| band of "marginal" for well-conditioned eigenvalues
UNCERTAINTY_FACTOR = 2.0  # band = max(VERDICT_TOL, this * the eigenvalue's FD uncertainty)
FD_EPS = 1e-6  # central-difference step of the state: rad (tangent), rad/s
# Central-difference step of inputs the map is (nearly) linear in: ctrl [N m] and the wrench
# the law sees [N, N m]. A step of 1e-6 there leaves round-off of ~2e-10 in B's position rows,
# which the law's gain (|K| ~ 2e3 for PF) amplifies to ~1e-7 in B K; 1e-3 leaves 2e-13, and
# truncation is nil (Euler: exactly linear; RK4: through M(q) of the stages, O(h^2)).
FD_EPS_INPUT = 1e-3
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
# Cross-check the sampled period map by direct FD only when it costs at most this many steps.
CROSS_CHECK_MAX_STEPS = 20000
TOOL_AXES = ("x", "y", "z", "rx", "ry", "rz")
CONTROLLER_STATE = "(controller state)"  # a mode with no joint motion: queue or sensor filter
METHODS = {
    "transitionFD": "mjd_transitionFD with the controller as control callback (continuous)",
    "step-FD": "own central FD of mj_step with the controller as control callback "
    "(continuous; mjd_transitionFD refuses RK4)",
    "sampled-augmented": "per-period map of the zero-order hold with the delay FIFO in the "
    "state, composed from per-step Jacobians and the law Jacobian",
}


# ------------------------------------------------------------------------------ results
@dataclass(frozen=True, eq=False)
class Mode:
    """One eigenvalue of A (one per complex-conjugate pair, Im >= 0) and what it moves.

    eigenvalue: discrete-time lambda per period T. magnitude: |lambda|. uncertainty: estimated
    FD error of lambda. s: log(lambda)/T [1/s] (real part -inf for lambda = 0).
    frequency_hz: |Im s|/(2 pi). damping_ratio: -Re s/|s| (nan for s = 0). neutral: |lambda|
    within max(VERDICT_TOL, UNCERTAINTY_FACTOR * uncertainty) of 1. joints: (name, share of
    |dq|^2) of the top joints. tool: (arm/axis, amplitude per unit |dq|) of the top tool axes
    (m/rad, rad/rad). A mode with no joint motion (a delay-queue or sensor-filter mode) has
    CONTROLLER_STATE as its only joint and tool entry.
    """

    eigenvalue: complex
    magnitude: float
    uncertainty: float
    s: complex
    frequency_hz: float
    damping_ratio: float
    neutral: bool
    joints: tuple[tuple[str, float], ...]
    tool: tuple[tuple[str, float], ...]

    def as_dict(self) -> dict[str, Any]:
        return {
            "eigenvalue": [self.eigenvalue.real, self.eigenvalue.imag],
            "magnitude": self.magnitude,
            "uncertainty": self.uncertainty,
            "s": [_finite_or_none(self.s.real), self.s.imag],
            "frequency_hz": self.frequency_hz,
            "damping_ratio": _finite_or_none(self.damping_ratio),
            "neutral": self.neutral,
            "joints": [[name, share] for name, share in self.joints],
            "tool": [[name, amp] for name, amp in self.tool],
        }


@dataclass(frozen=True, eq=False)
class Equilibrium:
    """Closed-loop rest state for the final setpoint.

    qpos (nq,) [rad]; qacc_residual: max|qacc| [rad/s^2] there at qvel = 0; iterations: Newton
    iterations in all; converged: last step < NEWTON_STEP_TOL rad, within NEWTON_MAX_TRAVEL
    of the start (and, after continuation, the setpoint reached); last_step [rad]; saturated:
    joints at their torque limit there (the linearisation is then of the clamped law);
    static_null_directions: near-zero singular values of d qacc / d q (neutral directions);
    sigma_min: smallest singular value of either arm's J; continuation_stages: 0 when Newton
    from the IK guess converged directly.
    """

    qpos: np.ndarray
    qacc_residual: float
    iterations: int
    converged: bool
    last_step: float
    saturated: tuple[str, ...]
    static_null_directions: int
    sigma_min: float = math.nan  # smallest singular value of either arm's J there
    continuation_stages: int = 0  # setpoint-continuation stages needed (0: direct Newton)

    @property
    def found(self) -> bool:
        """Newton converged to a regular (non-singular) configuration."""
        return self.converged and self.sigma_min >= SIGMA_MIN_SINGULAR


@dataclass(frozen=True, eq=False)
class Linearization:
    """The closed-loop linearisation of one scenario (see the module docstring).

    A: (n, n) Jacobian of the map over one period, state labels in ``state_labels``.
    method: a key of METHODS. period_s: T [s] (timestep, or P * timestep when sampled).
    spectral_radius: max |lambda|; growth_rate_per_s: log(rho)/T [1/s]; margin: 1 - rho.
    verdict: "stable" | "marginal" | "unstable". modes: every mode, |lambda| descending.
    qpos: equilibrium; qacc_residual [rad/s^2]. fd_error: ||A(eps) - A(2 eps)||_2 / ||A||_2.
    cross_check: max|A - A_check| / max|A| against the independent FD (None if not run).
    """

    scenario: str
    A: np.ndarray
    method: str
    period_s: float
    timestep_s: float
    period_steps: int
    delay_steps: int
    state_labels: tuple[str, ...]
    eigenvalues: np.ndarray
    spectral_radius: float
    growth_rate_per_s: float
    margin: float
    verdict: str
    modes: tuple[Mode, ...]
    qpos: np.ndarray
    qacc_residual: float
    equilibrium: Equilibrium
    fd_error: float
    cross_check: float | None
    cross_check_method: str | None
    wall_time_s: float
    info: dict[str, Any] = field(default_factory=dict)

    @property
    def most_dangerous(self) -> Mode:
        """The mode of largest |lambda|."""
        return self.modes[0]

    @property
    def slowest(self) -> Mode | None:
        """The stable mode of |lambda| closest to 1 from below (neutral ones excluded)."""
        stable = [m for m in self.modes if not m.neutral and m.magnitude < 1.0]
        return stable[0] if stable else None

    @property
    def neutral_modes(self) -> tuple[Mode, ...]:
        return tuple(m for m in self.modes if m.neutral)

    def as_dict(self) -> dict[str, Any]:
        """Every number, JSON-ready (complex as [re, im], non-finite as None)."""
        slowest = self.slowest
        out = {
            "scenario": self.scenario,
            "verdict": self.verdict,
            "method": self.method,
            "method_description": METHODS[self.method],
            "period_s": self.period_s,
            "timestep_s": self.timestep_s,
            "period_steps": self.period_steps,
            "delay_steps": self.delay_steps,
            "spectral_radius": self.spectral_radius,
            "growth_rate_per_s": self.growth_rate_per_s,
            "margin": self.margin,
            "verdict_tolerance": VERDICT_TOL,
            "fd_eps": FD_EPS,
            "fd_error": self.fd_error,
            "cross_check": self.cross_check,
            "cross_check_method": self.cross_check_method,
            "most_dangerous_mode": self.most_dangerous.as_dict(),
            "slowest_mode": None if slowest is None else slowest.as_dict(),
            "neutral_modes": [m.as_dict() for m in self.neutral_modes],
            "equilibrium": {
                "qpos": self.qpos.tolist(),
                "qacc_residual": self.qacc_residual,
                "newton_iterations": self.equilibrium.iterations,
                "continuation_stages": self.equilibrium.continuation_stages,
                "converged": self.equilibrium.converged,
                "found": self.equilibrium.found,
                "sigma_min": self.equilibrium.sigma_min,
                "last_step_rad": self.equilibrium.last_step,
                "saturated_joints": list(self.equilibrium.saturated),
                "static_null_directions": self.equilibrium.static_null_directions,
            },
            "modes": [m.as_dict() for m in self.modes],
            "eigenvalues": [[complex(v).real, complex(v).imag] for v in self.eigenvalues],
            "state_labels": list(self.state_labels),
            "A": self.A.tolist(),
            "wall_time_s": self.wall_time_s,
            **self.info,
        }
        return _json_safe(out)


def _finite_or_none(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def _json_safe(obj: Any) -> Any:
    """Non-finite floats -> None, recursively (strict JSON has no NaN or Infinity)."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_json_safe(v) for v in obj]
    return obj


# ------------------------------------------------------------------------------ helpers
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


def _ik_guess(setup: RunSetup) -> np.ndarray:
    """Home with the leader at its final target and the follower on the leader's grasp frame."""
    scene, model = setup.scene, setup.scene.model
    sp = setup.controller.references.setpoints[-1]
    data = scene.make_data()
    solve_site_pose(
        model, data, scene.leader.tool_site, scene.leader.qpos_adr, scene.leader.dof_adr,
        sp.p_1d, sp.R_1d,
    )  # fmt: skip
    mujoco.mj_kinematics(model, data)
    p_G = data.site_xpos[scene.grasp_site].copy()
    R_G = data.site_xmat[scene.grasp_site].reshape(3, 3).copy()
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
        mujoco.mj_forward(model, data)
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
    """The closed-loop rest state for the final setpoint (module doc): Newton from the IK
    guess; if that fails, continuation from home along the setpoint (module doc).

    Leaves ``setup.controller.setpoint`` at the final setpoint; installs the controller as
    the control callback only inside.
    """
    model, ctl, scene = setup.scene.model, setup.controller, setup.scene
    final = ctl.references.setpoints[-1]
    data = mujoco.MjData(model)
    act0 = setup.data.act.copy()
    q = _ik_guess(setup) if q_start is None else np.asarray(q_start, dtype=float).copy()
    stages, iterations = 0, 0
    with control_callback(ctl):
        ctl.setpoint = final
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
                ctl.setpoint = _blend(rest, final, target)
                trial = _newton(setup, data, q, act0, tol=1e-8, max_iter=8)
                iterations += trial.iterations
                if trial.converged:
                    q, lam, dlam, stages = trial.q, target, 2 * dlam, stages + 1
                else:
                    dlam /= 2
            ctl.setpoint = final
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
                mujoco.mj_forward(model, data)
                cols.append(data.qacc.copy())
            J[:, i] = (cols[0] - cols[1]) / (2 * NEWTON_EPS)
        data.qpos[:] = q
        mujoco.mj_forward(model, data)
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
    with control_callback(setup.controller):
        mujoco.mj_forward(model, data)  # ctrl = the law at rest (continuous mode uses it)
    return data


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


# ---------------------------------------------------------------------- sampled-mode map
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


# ------------------------------------------------------------------------------- analysis
def _modes(
    A: np.ndarray, A2: np.ndarray, T: float, model: mujoco.MjModel, J_tool: np.ndarray
) -> tuple[np.ndarray, list[Mode]]:
    """Eigen-analysis of A; A2 (the same map at twice the FD step) estimates the FD error."""
    lam, V = np.linalg.eig(A)
    dA = A - A2
    try:
        W = np.linalg.inv(V)  # rows: left eigenvectors, normalised so that W V = I
        first_order = np.abs(np.einsum("ij,jk,ki->i", W, dA, V))
    except np.linalg.LinAlgError:
        first_order = np.full(lam.shape, np.inf)
    lam2 = np.linalg.eigvals(A2)
    nearest = np.array([np.min(np.abs(lam2 - x)) for x in lam])
    uncertainty = np.maximum(first_order, nearest)
    names = _dof_names(model)
    nv = model.nv
    tool_labels = [f"{arm}/{ax}" for arm in ("leader", "follower") for ax in TOOL_AXES]
    modes = []
    for i in np.argsort(-np.abs(lam), kind="stable"):
        val = complex(lam[i])
        if val.imag < -1e-12 * max(abs(val), 1e-300):
            continue  # the conjugate of a listed mode
        mag = abs(val)
        unc = float(uncertainty[i])
        with np.errstate(divide="ignore", invalid="ignore"):
            s = complex(np.log(val) / T) if mag > 0 else complex(-math.inf, 0.0)
        zeta = -s.real / abs(s) if abs(s) > 0 and math.isfinite(s.real) else math.nan
        if s.real == -math.inf:
            zeta = 1.0
        v = V[:, i]
        total = np.linalg.norm(v)
        part = v[:nv] if np.linalg.norm(v[:nv]) > 1e-12 * total else v[nv : 2 * nv]
        norm = np.linalg.norm(part)
        if norm <= 1e-9 * total:  # lives in the controller's memory (queue, sensor filter)
            joints: tuple[tuple[str, float], ...] = ((CONTROLLER_STATE, 1.0),)
            tool: tuple[tuple[str, float], ...] = ((CONTROLLER_STATE, 0.0),)
        else:
            share = np.abs(part) ** 2 / norm**2
            order = np.argsort(-share, kind="stable")
            joints = tuple(
                (names[j], float(share[j]))
                for k, j in enumerate(order)
                if k == 0 or share[j] >= 0.05
            )[:4]
            amp = np.abs(J_tool @ (part / norm))
            tool = tuple(
                (tool_labels[j], float(amp[j])) for j in np.argsort(-amp, kind="stable")[:3]
            )
        tol = _band(unc)
        modes.append(
            Mode(
                eigenvalue=val,
                magnitude=mag,
                uncertainty=unc,
                s=s,
                frequency_hz=abs(s.imag) / (2 * math.pi),
                damping_ratio=float(zeta),
                neutral=abs(mag - 1.0) <= tol,
                joints=joints,
                tool=tool,
            )
        )
    return lam, modes


def _band(uncertainty: float) -> float:
    """Half-width of the marginal band around |lambda| = 1 for one eigenvalue."""
    return max(VERDICT_TOL, UNCERTAINTY_FACTOR * uncertainty)


def _verdict(modes: Sequence[Mode]) -> str:
    if any(m.magnitude > 1.0 + _band(m.uncertainty) for m in modes):
        return "unstable"
    if all(m.magnitude < 1.0 - _band(m.uncertainty) for m in modes):
        return "stable"
    return "marginal"


def _tool_jacobian(setup: RunSetup, q: np.ndarray) -> np.ndarray:
    model, scene = setup.scene.model, setup.scene
    d = mujoco.MjData(model)
    d.qpos[:] = q
    mujoco.mj_kinematics(model, d)
    mujoco.mj_comPos(model, d)
    J = np.zeros((12, model.nv))
    for k, arm in enumerate(scene.arms):
        mujoco.mj_jacSite(model, d, J[6 * k : 6 * k + 3], J[6 * k + 3 : 6 * k + 6], arm.tool_site)
    return J


# ------------------------------------------------------------------------------ the API
def linearize(
    scenario: Scenario | str,
    overrides: Sequence[str] = (),
    *,
    cross_check: bool | None = None,
    eps: float = FD_EPS,
) -> Linearization:
    """Linearise a scenario's closed loop at its final-setpoint equilibrium.

    ``scenario``: a Scenario, or a shipped name / .toml path loaded with ``overrides``.
    ``cross_check``: also compute A by the independent FD (continuous: own step FD vs
    mjd_transitionFD; sampled: direct FD of the augmented period map); None = when cheap
    (always for continuous; sampled if it costs <= CROSS_CHECK_MAX_STEPS physics steps).
    Raises ScenarioError for a scenario that cannot run.
    """
    t0 = time.perf_counter()
    if not isinstance(scenario, Scenario):
        scenario = load_scenario(scenario, overrides)
    setup = setup_run(scenario)
    model = setup.scene.model
    h = float(model.opt.timestep)
    eq = find_equilibrium(setup)
    base = _rest_data(setup, eq.qpos)
    check, check_method = None, None
    if setup.stepper.mode == "continuous":
        P, D = 1, 0
        with control_callback(setup.controller):
            if _is_rk4(model):
                method = "step-FD"
                A = step_jacobians_fd(model, base, eps)[0]
                A2 = step_jacobians_fd(model, base, 2 * eps)[0]
            else:
                method = "transitionFD"
                A = _transition_fd(model, base, eps, False)[0]
                A2 = _transition_fd(model, base, 2 * eps, False)[0]
                if cross_check is None or cross_check:
                    A_own = step_jacobians_fd(model, base, eps)[0]
                    check = float(np.max(np.abs(A - A_own)) / np.max(np.abs(A)))
                    check_method = "own central FD of mj_step (same eps)"
        queue, sensor_states = 0, 0
    else:
        method = "sampled-augmented"
        P, D = setup.stepper.period_steps, setup.stepper.delay_steps
        chain = SensorChain.of(setup)
        mats = []
        for k in (1.0, 2.0):
            e, e_u = k * eps, k * FD_EPS_INPUT
            K_x, K_w, H = law_jacobians(setup, base, e, e_u)
            if not chain.dim:
                K_x = K_x + K_w @ chain.D @ H  # the law sees the true wrench
            with control_callback(None):
                if _is_rk4(model):
                    A_s, B_s = step_jacobians_fd(model, base, e, with_ctrl=True, eps_u=e_u)
                else:
                    A_s, B_s = _transition_fd(model, base, e, True, e_u)
            mats.append(
                sampled_period_matrix(
                    A_s, B_s, K_x, P, D, K_w=K_w, H=H, chain=chain if chain.dim else None
                )
            )
        A, A2 = mats
        queue = _queue_layout(P, D)[0]
        sensor_states = chain.dim
        cost = 2 * A.shape[0] * P
        if cross_check or (cross_check is None and cost <= CROSS_CHECK_MAX_STEPS):
            with control_callback(None):
                nx = 2 * model.nv + model.na
                steps = np.full(A.shape[0], FD_EPS_INPUT)
                steps[:nx] = eps
                A_direct = _fd_of_map(sampled_period_map(setup, base, chain), steps)
            check = float(np.max(np.abs(A - A_direct)) / np.max(np.abs(A)))
            check_method = "direct central FD of the augmented period map (same eps)"
    T = P * h
    A_norm = float(np.linalg.norm(A, 2))
    dA = float(np.linalg.norm(A - A2, 2))
    lam, modes = _modes(A, A2, T, model, _tool_jacobian(setup, eq.qpos))
    rho = float(np.max(np.abs(lam)))
    with np.errstate(divide="ignore"):
        growth = float(np.log(rho) / T) if rho > 0 else -math.inf
    from dualarm_sim.runner import versions

    return Linearization(
        scenario=scenario.name,
        A=A,
        method=method,
        period_s=T,
        timestep_s=h,
        period_steps=P,
        delay_steps=D,
        state_labels=_state_labels(model, sensor_states, queue),
        eigenvalues=lam,
        spectral_radius=rho,
        growth_rate_per_s=growth,
        margin=1.0 - rho,
        verdict=_verdict(modes),
        modes=tuple(modes),
        qpos=eq.qpos,
        qacc_residual=eq.qacc_residual,
        equilibrium=eq,
        fd_error=dA / max(A_norm, 1e-300),
        cross_check=check,
        cross_check_method=check_method,
        wall_time_s=time.perf_counter() - t0,
        info={
            "strategy": scenario.controller.strategy,
            "mode": scenario.controller.mode,
            "integrator": scenario.model.integrator,
            **versions(),
        },
    )


LATE_FRACTION = 0.25  # "late" = the last quarter of a run
GROWING_RATIO = 1.2  # max|qvel| ratio (second / first half after the last step): growing


@dataclass(frozen=True, eq=False)
class Simulated:
    """What a run of the scenario did, for comparison with the linearised verdict.

    status / verdict: the runner's (summary.json). outcome, the first that applies:
    "diverged" (status); "settled" (converged_at_s is set); "saturated-oscillation" (joints
    still hit their torque limits in the last LATE_FRACTION of the run: a bounded limit cycle,
    typically of a linearly unstable loop held by the limits); "growing" (after the last
    setpoint step, max|qvel| over the second half of the rest of the run exceeds GROWING_RATIO
    times that over the first half: an instability too slow to run away in the time
    simulated); "settling" (still moving, not growing). late_saturated: fraction of the late
    steps with a clamped joint. speed_ratio: that max|qvel| ratio.
    """

    status: str
    verdict: str
    outcome: str
    late_saturated: float
    speed_ratio: float
    summary: dict[str, Any]


def simulate(scenario: Scenario, duration: float | None = None) -> Simulated:
    """Run the scenario (optionally shortened to ``duration`` s) into a temporary directory,
    with no sinks, and classify what it did (`Simulated`)."""
    import tempfile

    from dualarm_sim.runner import run
    from dualarm_sim.scenario import scenario_from_dict, scenario_to_dict

    if duration is not None:
        raw = scenario_to_dict(scenario)
        raw["run"]["duration"] = float(duration)
        scenario = scenario_from_dict(scenario.name, raw)
    with tempfile.TemporaryDirectory(prefix="dualarm-linearize-") as tmp:
        result = run(scenario, out_dir=Path(tmp) / "run")
    summary = result.summary
    n = result.monitor.n_observed
    late = np.asarray(result.monitor.saturated[max(1, int(n * (1 - LATE_FRACTION))) : n])
    late_saturated = float(np.mean(late)) if late.size else 0.0
    # Growth: max|qvel| over the second half of the run after its last setpoint step, over
    # the first half (a step excites motion that then decays in a stable loop).
    times = [st.t for st in scenario.targets.steps] + [
        st.t for st in scenario.controller.force_steps
    ]
    k0 = min(n - 1, round(max(times, default=0.0) / scenario.model.timestep) + 1)
    k1 = (k0 + n) // 2
    qvel = np.abs(np.asarray(result.monitor.qvel[:n]))
    before = float(np.max(qvel[k0:k1])) if k1 > k0 else 0.0
    after = float(np.max(qvel[k1:n])) if n > k1 else 0.0
    ratio = after / before if before > 0 else (math.inf if after > 0 else 1.0)
    if summary["status"] == "diverged":
        outcome = "diverged"
    elif summary.get("converged_at_s") is not None:
        outcome = "settled"
    elif late_saturated > 0:
        outcome = "saturated-oscillation"
    elif ratio > GROWING_RATIO:
        outcome = "growing"
    else:
        outcome = "settling"
    return Simulated(summary["status"], summary["verdict"], outcome, late_saturated, ratio, summary)


def agrees(lin: Linearization, sim: Simulated) -> bool:
    """The agreement rule: linearised "unstable" <=> the run diverged (status "diverged");
    "stable" and "marginal" <=> it completed."""
    return (sim.status == "diverged") == (lin.verdict == "unstable")


def agrees_outcome(lin: Linearization, sim: Simulated) -> bool:
    """The finer rule: "unstable" <=> the run diverged, ended in a saturated oscillation (the
    limit cycle a linearly unstable loop falls into when torque limits bound it) or was still
    growing at its end."""
    lost = sim.outcome in ("diverged", "saturated-oscillation", "growing")
    return lost == (lin.verdict == "unstable")


# ---------------------------------------------------------------------------------- CLI
def _describe_mode(m: Mode) -> tuple[str, str]:
    """Two lines about one mode: its eigenvalue numbers, then what it moves."""
    lam, s = m.eigenvalue, m.s
    s_txt = "-inf" if not math.isfinite(s.real) else f"{s.real:.4g}{s.imag:+.4g}j"
    zeta = "n/a" if not math.isfinite(m.damping_ratio) else f"{m.damping_ratio:.3g}"
    first = (
        f"|lambda| {m.magnitude:.9f} (lambda {lam.real:.6f}{lam.imag:+.6f}j, "
        f"+-{m.uncertainty:.1g}), s {s_txt} 1/s, f {m.frequency_hz:.4g} Hz, zeta {zeta}"
        + (", neutral" if m.neutral else "")
    )
    joints = ", ".join(f"{n} {100 * w:.0f}%" for n, w in m.joints)
    tool = ", ".join(f"{n} {a:.2g}" for n, a in m.tool)
    return first, f"joints {joints}; tool {tool}"


def print_report(lin: Linearization, n_modes: int = 8, out: Any = None) -> None:
    """Rich tables: summary, the most dangerous / slowest / neutral modes in full, then the
    top ``n_modes`` modes by |lambda|, one line each."""
    from rich.console import Console
    from rich.table import Table

    out = out or Console(highlight=False, soft_wrap=True)
    colour = {"stable": "green", "unstable": "red"}.get(lin.verdict, "yellow")
    t = Table(show_header=False, box=None)
    verdict = f"[bold {colour}]{lin.verdict}[/]"
    if lin.verdict == "unstable":
        verdict += f" (rho exceeds 1 by {-lin.margin:.3g})"
    elif lin.verdict == "stable":
        verdict += f" (margin 1 - rho = {lin.margin:.3g})"
    else:
        verdict += f" ({len(lin.neutral_modes)} neutral modes)"
    t.add_row("verdict", verdict)
    per = "period" if lin.method == "sampled-augmented" else "step"
    eq = lin.equilibrium
    if eq.found:
        eq_txt = "found"
    elif eq.converged:
        eq_txt = "[bold red]NOT found[/] (Newton converged at a singular point)"
    else:
        eq_txt = "[bold red]NOT found[/] (Newton did not converge: linearised at its last iterate)"
    rows = [
        ("scenario", f"{lin.scenario} ({lin.info['strategy']}, {lin.info['mode']}, "
         f"{lin.info['integrator']})"),
        ("method", f"{lin.method}: {METHODS[lin.method]}"),
        ("period T", f"{lin.period_s:.6g} s = {lin.period_steps} x {lin.timestep_s:g} s"
         + (f", output delay {lin.delay_steps} steps" if per == "period" else "")),
        ("state", f"{lin.A.shape[0]} = 2 nv" + (
            f" + {lin.A.shape[0] - 2 * len(lin.qpos)} (sensor chain, delay queue)"
            if lin.A.shape[0] > 2 * len(lin.qpos) else "")),
        (f"spectral radius / {per}", f"{lin.spectral_radius:.12f}"),
        ("growth rate log(rho)/T", f"{lin.growth_rate_per_s:.6g} 1/s"),
        ("equilibrium", f"{eq_txt}: {eq.iterations} Newton steps, max|qacc| "
         f"{lin.qacc_residual:.2g} rad/s^2, sigma_min(J) {eq.sigma_min:.3g}"),
        ("saturated there", ", ".join(eq.saturated) or "none"),
        ("null directions", f"{eq.static_null_directions} (of d qacc / d q)"),
        ("FD error", f"{lin.fd_error:.2g} (||A(eps) - A(2 eps)|| / ||A||, eps {FD_EPS:g})"),
        ("cross-check", "not run" if lin.cross_check is None
         else f"{lin.cross_check:.2g} ({lin.cross_check_method})"),
        ("wall time", f"{lin.wall_time_s * 1e3:.0f} ms"),
    ]  # fmt: skip
    for key, value in rows:
        t.add_row(key, value)
    picked: list[tuple[str, Mode]] = [("most dangerous", lin.most_dangerous)]
    if lin.slowest is not None:
        picked.append(("slowest", lin.slowest))
    picked += [("neutral", m) for m in lin.neutral_modes if m is not lin.most_dangerous]
    for role, m in picked:
        first, second = _describe_mode(m)
        t.add_row(role, first)
        t.add_row("", second)
    out.print(t)
    table = Table(title=f"top {min(n_modes, len(lin.modes))} of {len(lin.modes)} modes")
    for col in ("#", "|lambda|", "f [Hz]", "zeta", "joint", "tool"):
        table.add_column(col, justify="left" if col in ("joint", "tool") else "right")
    for k, m in enumerate(lin.modes[:n_modes]):
        zeta = "n/a" if not math.isfinite(m.damping_ratio) else f"{m.damping_ratio:.3g}"
        table.add_row(
            str(k + 1), f"{m.magnitude:.9f}", f"{m.frequency_hz:.4g}", zeta,
            f"{m.joints[0][0]} {100 * m.joints[0][1]:.0f}%", m.tool[0][0],
        )  # fmt: skip
    out.print(table)


def cmd_linearize(args: argparse.Namespace) -> int:
    """``dualarm linearize``: print the report; --json writes every number."""
    from rich.console import Console

    from dualarm_sim.scenario import DEFAULT_SCENARIO

    scenario = load_scenario(args.scenario or DEFAULT_SCENARIO, args.set)
    lin = linearize(scenario, cross_check=False if args.no_cross_check else None)
    out = Console(highlight=False, soft_wrap=True)
    print_report(lin, n_modes=args.modes, out=out)
    payload = lin.as_dict()
    if args.simulate is not None:
        sim = simulate(scenario, args.simulate if args.simulate > 0 else None)
        ok, ok_outcome = agrees(lin, sim), agrees_outcome(lin, sim)
        keys = ("sim_time_s", "diverged_at_s", "divergence_reason", "saturated_steps",
                "converged_at_s")  # fmt: skip
        payload["simulated"] = {
            "status": sim.status,
            "verdict": sim.verdict,
            "outcome": sim.outcome,
            "late_saturated_fraction": sim.late_saturated,
            "late_speed_ratio": sim.speed_ratio,
            **{k: sim.summary.get(k) for k in keys},
        }
        payload["agrees_with_simulation"] = ok
        payload["agrees_with_simulated_outcome"] = ok_outcome

        def mark(flag: bool) -> str:
            return "[green]agrees[/]" if flag else "[red]disagrees[/]"

        out.print(
            f"simulated {sim.summary['sim_time_s']:g} s: status {sim.status}, verdict "
            f"{sim.verdict}, outcome {sim.outcome} (late saturation "
            f"{100 * sim.late_saturated:.0f}%): status {mark(ok)}, outcome {mark(ok_outcome)} "
            f"with '{lin.verdict}'"
        )
    if args.json:
        text = json.dumps(_json_safe(payload), indent=2, allow_nan=False)
        Path(args.json).write_text(text + "\n")
        out.print(f"wrote {args.json}")
    return 0


def add_linearize_parser(sub: Any) -> argparse.ArgumentParser:
    """Register ``dualarm linearize`` on the CLI's subparsers."""
    from dualarm_sim.scenario import DEFAULT_SCENARIO

    p = sub.add_parser(
        "linearize",
        help="closed-loop Jacobian at the equilibrium, its modes and a stability verdict",
        description="Find the closed-loop equilibrium of a scenario (final setpoint), compute "
        "the discrete-time Jacobian of the map the runner iterates (one step, or one control "
        "period with the delay queue), its spectral radius, slowest and most dangerous modes, "
        "and a verdict: stable / marginal / unstable.",
    )
    p.add_argument(
        "scenario", nargs="?", help=f"shipped name or .toml path (default {DEFAULT_SCENARIO})"
    )
    p.add_argument(
        "--set", action="append", default=[], metavar="KEY.PATH=VALUE",
        help="override a scenario field, e.g. --set model.ks=1e6 (repeatable)",
    )  # fmt: skip
    p.add_argument("--json", metavar="OUT", help="write every number (A, modes, ...) here")
    p.add_argument("--modes", type=int, default=8, help="modes to list (default 8)")
    p.add_argument(
        "--simulate", nargs="?", type=float, const=0.0, default=None, metavar="SECONDS",
        help="also run the scenario (its duration, or SECONDS) and compare the outcome",
    )  # fmt: skip
    p.add_argument(
        "--no-cross-check", action="store_true", help="skip the independent FD cross-check"
    )
    p.set_defaults(func=cmd_linearize)
    return p
