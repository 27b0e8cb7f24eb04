"""The monitor's verdict and the summary statistics it rests on (THEORY section 4).

Verdicts, in the order they are decided:

* ``diverged``: the run did not finish (non-finite state, a MuJoCo warning, runaway speed).
* ``indefinite``: V's potential part is not positive definite about the equilibrium (the
  smallest eigenvalue of its Hessian in joint coordinates is <= PD_REL_TOL * the largest), so a
  non-increasing V certifies nothing.
* ``inconclusive``: the audit does not close: ``audit_residual_rel_rms`` exceeds the
  integrator's tolerance, i.e. the V formula does not describe this run (unmodelled power).
* ``violated``: measured dV/dt exceeds its numerical tolerance at some audited step; the first
  time and the largest excess are reported.
* ``certified``: none of the above.

Tolerances and why:

* AUDIT_REL_TOL: RK4 is fourth order and the stencil too; at ks = 1e4, 1 ms the relative rms
  residual is ~1e-6 (benchmarks/bench_audit.py), so 1e-3 leaves three decades of margin yet
  catches unmodelled power of 0.1 % of the dissipation. Euler and implicitfast are first
  order: their residual is 2-4 % at 1 ms (MUJOCO_NOTES) and halves with dt, so 0.1. Sampled
  control makes the applied torque jump at each sample: the stencil straddles those kinks
  (error O(h)), so sampled runs get the first-order tolerance too.
* Relative residuals are rms(residual) / rms(scale) and max|residual| / max(scale) over the
  audited steps, with scale = |predicted| + |known| + |dK/dt|: the power flows the audit has to
  explain (dK/dt, the kinetic/potential exchange, keeps the scale honest when nothing
  dissipates).
* dV/dt tolerance at step k: AUDIT_REL_TOL * (max of scale over k-4..k+4, the reach of a
  stencil) + POS_ABS_TOL_W +
  ROUNDOFF * max|V| / h (the stencil amplifies round-off of V by ~1.5/h). A step beyond it is a
  positive dV/dt the integration error cannot explain.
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
from dualarm_sim.scene import Scene

AUDIT_REL_TOL = {"RK4": 1e-3, "Euler": 0.1, "implicitfast": 0.1}
SAMPLED_AUDIT_REL_TOL = 0.1
POS_ABS_TOL_W = 1e-9
ROUNDOFF = 1e-13
PD_REL_TOL = 1e-6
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


def potential_hessian(
    scene: Scene, form: LyapunovForm, setpoint: Setpoint, q_start: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Equilibrium q* of V's potential part near q_start, and its Hessian there (nq, nq).

    Newton iterations on finite differences (central, steps 1e-6 rad for the gradient and
    1e-4 rad for the Hessian: truncation ~1e-8 relative, round-off ~1e-8 of U). Newton also
    converges to a saddle, which is what an indefinite V has.
    """
    data = mujoco.MjData(scene.model)
    nq = scene.model.nq

    def U(q: np.ndarray) -> float:
        return potential(form, _geometry_at(scene, data, q), setpoint)

    def hessian(q: np.ndarray, eps: float = 1e-4) -> np.ndarray:
        H = np.empty((nq, nq))
        E = np.eye(nq) * eps
        for i in range(nq):
            for j in range(i, nq):
                H[i, j] = H[j, i] = (
                    U(q + E[i] + E[j])
                    - U(q + E[i] - E[j])
                    - U(q - E[i] + E[j])
                    + U(q - E[i] - E[j])
                ) / (4 * eps * eps)
        return H

    def gradient(q: np.ndarray, eps: float = 1e-6) -> np.ndarray:
        E = np.eye(nq) * eps
        return np.array([(U(q + E[i]) - U(q - E[i])) / (2 * eps) for i in range(nq)])

    q = q_start.copy()
    H = hessian(q)
    for _ in range(8):
        grad = gradient(q)
        if np.linalg.norm(grad) < 1e-9:
            break
        q = q - np.linalg.lstsq(H, grad, rcond=1e-12)[0]
        H = hessian(q)
    return q, H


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


def decide(
    series: MonitorSeries,
    *,
    form: LyapunovForm,
    scene: Scene,
    final_setpoint: Setpoint,
    q_final: np.ndarray,
    integrator: str,
    sampled: bool,
    diverged: bool,
) -> Verdict:
    """Compute the summary statistics and the verdict of a run's monitor series."""
    f = series.fields
    V, dVdt = f["V"], f["dVdt"]
    h = float(scene.model.opt.timestep)
    audited = series.audited & np.isfinite(dVdt)
    # The power flows the audit explains: dissipation, known terms and the kinetic/potential
    # exchange. The residual is judged against them (an undamped system has no dissipation).
    scale = np.abs(f["dVdt_predicted"]) + np.abs(f["P_known"]) + np.abs(f["dKdt"])
    tol_rel = SAMPLED_AUDIT_REL_TOL if sampled else AUDIT_REL_TOL[integrator]
    vmax = float(np.max(np.abs(V))) if V.size else 0.0
    # A stencil's error depends on the power flows over its whole window (up to four steps
    # either side), so the tolerance at k scales with their maximum there.
    window_scale = scale.copy()
    for shift in range(1, 5):
        window_scale[shift:] = np.maximum(window_scale[shift:], scale[:-shift])
        window_scale[:-shift] = np.maximum(window_scale[:-shift], scale[shift:])
    tol_pos = tol_rel * window_scale + POS_ABS_TOL_W + ROUNDOFF * vmax / h
    excess = np.where(audited, dVdt - tol_pos, -np.inf)
    positive = excess > 0
    first = float(series.t[np.argmax(positive)]) if positive.any() else None
    res = f["residual"][audited]
    ref = scale[audited]
    rms_ref = float(np.sqrt(np.mean(ref**2))) if ref.size else 0.0
    max_ref = float(np.max(np.abs(ref))) if ref.size else 0.0
    floor = POS_ABS_TOL_W + ROUNDOFF * vmax / h
    rel_rms = float(np.sqrt(np.mean(res**2))) / max(rms_ref, floor) if res.size else float("nan")
    rel_max = float(np.max(np.abs(res))) / max(max_ref, floor) if res.size else float("nan")
    kin_err = np.abs(f["energy_mujoco_kinetic"] - f["kinetic_joint_space"])
    spring_err = np.abs(f["energy_mujoco_spring"] - f["V_spring"])
    # 1 uJ floor: below it both energies are round-off and a ratio would mean nothing.
    energy_scale = max(float(np.max(f["kinetic_joint_space"] + f["V_spring"])), 1e-6)
    mismatch = float(np.max(kin_err + spring_err)) / energy_scale if V.size else float("nan")
    if diverged or not np.all(np.isfinite(q_final)):
        eig = np.array([np.nan])
    else:
        _, H = potential_hessian(scene, form, final_setpoint, q_final)
        eig = np.linalg.eigvalsh(H)
    min_eig, max_eig = float(eig.min()), float(eig.max())
    if diverged:
        verdict = "diverged"
    elif not min_eig > PD_REL_TOL * max_eig:
        verdict = "indefinite"
    elif not rel_rms <= tol_rel:
        verdict = "inconclusive"
    elif positive.any():
        verdict = "violated"
    else:
        verdict = "certified"
    return Verdict(
        verdict=verdict,
        V0=float(V[0]) if V.size else float("nan"),
        V_end=float(V[-1]) if V.size else float("nan"),
        V_min=float(np.min(V)) if V.size else float("nan"),
        max_dVdt=float(np.max(dVdt[audited])) if audited.any() else float("nan"),
        frac_steps_dVdt_positive=float(np.mean(positive)) if V.size else 0.0,
        first_violation_s=first,
        max_violation_W=float(np.max(excess[audited]) + 0.0) if positive.any() else 0.0,
        audit_residual_rel_rms=rel_rms,
        audit_residual_rel_max=rel_max,
        audit_tolerance=tol_rel,
        mujoco_energy_mismatch=mismatch,
        converged_at_s=None if diverged else convergence_time(series),
        V_hessian_min_eig=min_eig,
        V_hessian_max_eig=max_eig,
    )
