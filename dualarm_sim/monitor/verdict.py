"""The monitor's verdict and the summary statistics it rests on (THEORY section 4).

Verdicts, in the order they are decided:

* ``diverged``: the run did not finish (non-finite state, a MuJoCo warning, runaway speed).
* ``indefinite``: V's potential part is not positive definite about the equilibrium (the
  smallest eigenvalue of its Hessian in joint coordinates is <= PD_REL_TOL * the largest), so a
  non-increasing V certifies nothing. The equilibrium is the stationary point where the run
  settled, or, if it did not settle, the one nearest home (`potential_hessian`).
* ``inconclusive``: the audit does not close: ``audit_residual_rel_rms`` exceeds the
  integrator's tolerance, i.e. the V formula does not describe this run (unmodelled power); or
  no stationary point of V was found, so definiteness is unknown. It is decided before
  ``violated``: a positive dV/dt that the power balance cannot explain is not attributed to
  the law (``first_violation_s`` and ``max_dVdt`` still report it).
* ``violated``: measured dV/dt exceeds its numerical tolerance at some audited step; the first
  time and the largest excess are reported.
* ``certified``: none of the above.

Tolerances and why:

* AUDIT_REL_TOL: RK4 is fourth order and the stencil too; at ks = 1e4, 1 ms the relative rms
  residual is ~1e-6 (benchmarks/bench_audit.py), so 1e-3 leaves three decades of margin yet
  catches unmodelled power of 0.1 % of the dissipation. Euler and implicitfast are first
  order: their residual is 2-4 % at 1 ms (MUJOCO_NOTES) and halves with dt, so 0.1. Sampled
  control makes the applied torque jump at each sample; the monitor keeps every stencil inside
  one hold interval, so sampled runs are audited at their integrator's accuracy too (RK4 at
  0.25 ms with a 500 Hz ZOH: ~1e-8). With fewer than four physics steps per control period no
  stencil fits and nothing is audited: the audit cannot close and the verdict says so.
* Relative residuals are rms(residual) / rms(scale) and max|residual| / max(scale) over the
  audited steps, with scale = |predicted| + |known| + |dK/dt|: the power flows the audit has to
  explain (dK/dt, the kinetic/potential exchange, keeps the scale honest when nothing
  dissipates).
* dV/dt tolerance at step k: AUDIT_REL_TOL * (max of scale over k-4..k+4, the reach of a
  stencil) + POS_ABS_TOL_W +
  ROUNDOFF * (max |V| over k-4..k+4) / h (the stencil amplifies round-off of the five V values
  it reads by ~1.5/h; the window's max bounds them, where the whole run's max|V| would loosen
  the tolerance of a quiet step by the largest V of the run, and would not be known until the
  run ends: the statistics stream block by block, monitor/statistics.py). A step beyond it is
  a positive dV/dt the integration error cannot explain.
* PD_REL_TOL = 1e-8: the finite-difference Hessian's truncation error is ~1e-8 of its largest
  curvature (steps of 1e-4 rad), and a stiff F/T sensor (ks ~ 1e6-1e7 N/m) makes the largest
  eigenvalue ~1e6-1e7 while the softest direction (the rotational PD) stays ~1-10 J/rad^2, so a
  larger relative threshold would call a positive definite V indefinite.
* Convergence: tool speeds below 1e-3 m/s and 1e-2 rad/s and tool positions within 1e-3 m of
  their final values, from ``converged_at_s`` to the end of the run.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from dualarm_sim.controllers.references import Setpoint
from dualarm_sim.monitor.energy_monitor import MonitorSeries
from dualarm_sim.monitor.lyapunov import Geometry, LyapunovForm, potential
from dualarm_sim.monitor.statistics import AuditStatistics
from dualarm_sim.scene import Scene

AUDIT_REL_TOL = {"RK4": 1e-3, "Euler": 0.1, "implicitfast": 0.1}
POS_ABS_TOL_W = 1e-9
ROUNDOFF = 1e-13
PD_REL_TOL = 1e-8
EQUILIBRIUM_GRAD_TOL = 1e-8
NEWTON_ITERATIONS = 30
NEWTON_MAX_TRAVEL = 1.0  # [rad] a search that goes further has left the start's basin
CONVERGED_SPEED = (1e-3, 1e-2)  # [m/s], [rad/s]
CONVERGED_POSITION = 1e-3  # [m]
VERDICTS = ("certified", "indefinite", "violated", "inconclusive", "diverged")


@dataclass(frozen=True)
class Verdict:
    """The monitor's conclusions; every field goes into summary.json."""

    verdict: str
    V0: float
    V_end: float
    V_min: float
    max_dVdt: float
    frac_steps_dVdt_positive: float
    first_violation_s: float | None
    max_violation_W: float
    audit_residual_rel_rms: float
    audit_residual_rel_max: float
    audit_tolerance: float
    mujoco_energy_mismatch: float
    converged_at_s: float | None
    V_hessian_min_eig: float
    V_hessian_max_eig: float
    V_equilibrium_found: bool

    def as_dict(self) -> dict[str, float | str | None]:
        return dict(self.__dict__)


def _geometry_at(scene: Scene, data: mujoco.MjData, q: np.ndarray) -> Geometry:
    data.qpos[:] = q
    mujoco.mj_kinematics(scene.model, data)
    sites = [scene.leader.tool_site, scene.follower.tool_site]
    return Geometry(
        p=data.site_xpos[sites].copy(),
        R=data.site_xmat[sites].reshape(2, 3, 3).copy(),
        p_G=data.site_xpos[scene.grasp_site].copy(),
        R_G=data.site_xmat[scene.grasp_site].reshape(3, 3).copy(),
    )


@dataclass(frozen=True)
class Equilibrium:
    """A stationary point q* of V's potential part and its Hessian there.

    q: joint positions [rad] (nq,); H: Hessian [J/rad^2] (nq, nq); grad_norm: |grad U(q*)|
    [J/rad]; found: the search converged (|grad U| <= EQUILIBRIUM_GRAD_TOL * max|eig H| * 1 rad,
    i.e. q* is within ~1e-8 rad of the stationary point).
    """

    q: np.ndarray
    H: np.ndarray
    grad_norm: float
    found: bool


def potential_hessian(
    scene: Scene,
    form: LyapunovForm,
    setpoint: Setpoint,
    q_starts: tuple[np.ndarray, ...],
) -> Equilibrium:
    """The stationary point of V's potential part nearest the given starts, and its Hessian.

    Plain Newton on finite differences (central; 1e-6 rad for the gradient, 1e-4 rad for the
    Hessian: truncation ~1e-8 of the largest curvature; the gradient's noise floor is ~1e-7
    J/rad). Newton converges to a saddle as well as to a minimum, which is what an indefinite
    V has near its equilibrium; a search that travels more than NEWTON_MAX_TRAVEL from its
    start has left that start's basin and is abandoned. The starts are tried in order and the
    first that converges is returned; if none does, the first start's last iterate is
    returned with ``found = False``.
    """
    data = mujoco.MjData(scene.model)
    nq = scene.model.nq
    sites = [scene.leader.tool_site, scene.follower.tool_site]

    def U(qs: np.ndarray) -> np.ndarray:
        """U at each row of qs (m, nq): kinematics one by one, the potential vectorised
        (a per-point potential call cost ~10x the kinematics; a run's fixed cost)."""
        p, R = np.empty((len(qs), 2, 3)), np.empty((len(qs), 2, 3, 3))
        p_G, R_G = np.empty((len(qs), 3)), np.empty((len(qs), 3, 3))
        for n, q in enumerate(qs):
            data.qpos[:] = q
            mujoco.mj_kinematics(scene.model, data)
            p[n], R[n] = data.site_xpos[sites], data.site_xmat[sites].reshape(2, 3, 3)
            p_G[n], R_G[n] = (
                data.site_xpos[scene.grasp_site],
                data.site_xmat[scene.grasp_site].reshape(3, 3),
            )
        return np.asarray(potential(form, Geometry(p=p, R=R, p_G=p_G, R_G=R_G), setpoint))

    def hessian(q: np.ndarray, eps: float = 1e-4) -> np.ndarray:
        E = np.eye(nq) * eps
        i, j = np.triu_indices(nq)
        Ei, Ej = E[i], E[j]
        u = U(np.concatenate([q + Ei + Ej, q + Ei - Ej, q - Ei + Ej, q - Ei - Ej]))
        a, b, c, d = u.reshape(4, len(i))
        H = np.empty((nq, nq))
        H[i, j] = H[j, i] = (a - b - c + d) / (4 * eps * eps)
        return H

    def gradient(q: np.ndarray, eps: float = 1e-6) -> np.ndarray:
        E = np.eye(nq) * eps
        u = U(np.concatenate([q + E, q - E]))
        return (u[:nq] - u[nq:]) / (2 * eps)

    first: Equilibrium | None = None
    for q_start in q_starts:
        q = np.array(q_start, dtype=float)
        H, grad = hessian(q), gradient(q)
        found = False
        for _ in range(NEWTON_ITERATIONS):
            tol = EQUILIBRIUM_GRAD_TOL * max(float(np.max(np.abs(np.linalg.eigvalsh(H)))), 1e-12)
            if np.linalg.norm(grad) <= tol:
                found = True
                break
            q = q - np.linalg.lstsq(H, grad, rcond=1e-12)[0]
            if np.max(np.abs(q - q_start)) > NEWTON_MAX_TRAVEL:
                break  # wandered off to another branch: not the equilibrium near this start
            H, grad = hessian(q), gradient(q)
        result = Equilibrium(q=q, H=H, grad_norm=float(np.linalg.norm(grad)), found=found)
        if found:
            return result
        first = result if first is None else first
    assert first is not None
    return first


def convergence_time(series: MonitorSeries) -> float | None:
    """First time from which tools are still and at their final positions; None if never."""
    v_ok = np.all(series.speed[:, :, 0] < CONVERGED_SPEED[0], axis=1)
    w_ok = np.all(series.speed[:, :, 1] < CONVERGED_SPEED[1], axis=1)
    dist = np.linalg.norm(series.p_tool - series.p_tool[-1], axis=2)
    ok = v_ok & w_ok & np.all(dist < CONVERGED_POSITION, axis=1)
    if not ok[-1]:
        return None
    bad = np.flatnonzero(~ok)
    first = 0 if bad.size == 0 else bad[-1] + 1
    return float(series.t[first])


def audit_statistics(integrator: str, h: float) -> AuditStatistics:
    """An empty accumulator of the statistics `decide` rests on, with this module's
    tolerances (feed it a run's rows block by block)."""
    return AuditStatistics(
        h=h,
        tol_rel=AUDIT_REL_TOL[integrator],
        pos_abs_tol=POS_ABS_TOL_W,
        roundoff=ROUNDOFF,
        converged_speed=CONVERGED_SPEED,
        converged_position=CONVERGED_POSITION,
    )


def decide(
    series: MonitorSeries | AuditStatistics,
    *,
    form: LyapunovForm,
    scene: Scene,
    final_setpoint: Setpoint,
    q_final: np.ndarray,
    q_home: np.ndarray,
    integrator: str,
    diverged: bool,
) -> Verdict:
    """Compute the summary statistics and the verdict of a run's monitor series, or from
    the statistics accumulated over its blocks (`audit_statistics`; the same numbers)."""
    h = float(scene.model.opt.timestep)
    tol_rel = AUDIT_REL_TOL[integrator]
    if isinstance(series, AuditStatistics):
        stats = series
        stats.finish()
    else:
        stats = audit_statistics(integrator, h)
        stats.feed(series.fields, series.audited, series.speed, series.p_tool)
        stats.finish()
    if stats.tol_rel != tol_rel or stats.h != h:
        raise ValueError("statistics accumulated for another integrator or timestep")
    rel_rms = stats.rel_rms
    converged_at = None if diverged else stats.converged_at_s
    found = False
    if diverged or not np.all(np.isfinite(q_final)):
        eig = np.array([np.nan])
    else:
        # The equilibrium the run was meant to reach: where it settled if it did, otherwise
        # the stationary point nearest home.
        starts = (q_final, q_home) if converged_at is not None else (q_home, q_final)
        equilibrium = potential_hessian(scene, form, final_setpoint, starts)
        eig = np.linalg.eigvalsh(equilibrium.H)
        found = equilibrium.found
    min_eig, max_eig = float(eig.min()), float(eig.max())
    positive = stats.n_positive > 0
    if diverged:
        verdict = "diverged"
    elif found and not min_eig > PD_REL_TOL * max_eig:
        verdict = "indefinite"
    elif not found or not rel_rms <= tol_rel:
        verdict = "inconclusive"
    elif positive:
        verdict = "violated"
    else:
        verdict = "certified"
    return Verdict(
        verdict=verdict,
        V0=stats.V0,
        V_end=stats.V_end,
        V_min=stats.V_min if stats.n else float("nan"),
        max_dVdt=stats.max_dVdt if stats.n_audited else float("nan"),
        frac_steps_dVdt_positive=stats.n_positive / stats.n if stats.n else 0.0,
        first_violation_s=stats.first_violation_s,
        max_violation_W=stats.max_excess + 0.0 if positive else 0.0,
        audit_residual_rel_rms=rel_rms,
        audit_residual_rel_max=stats.rel_max,
        audit_tolerance=tol_rel,
        mujoco_energy_mismatch=stats.energy_mismatch,
        converged_at_s=converged_at,
        V_hessian_min_eig=min_eig,
        V_hessian_max_eig=max_eig,
        V_equilibrium_found=found,
    )
