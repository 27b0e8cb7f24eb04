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
* ``inconclusive`` also when ``audited_fraction`` < COVERAGE_MIN: too little of the run was
  audited for a certificate of the whole run (a 16 ms output delay at 500 Hz audits 19 of
  1001 states: the delay queue holds the first command longer than any later hold interval).
* ``violated``: continuous mode: measured dV/dt exceeds its numerical tolerance at some
  audited step; sampled mode: V rises over some control period beyond its tolerance (the
  discrete-time certificate, THEORY section 8; inside a hold interval V may rise, the ZOH
  injects energy there, so in-interval dV/dt is reported but not judged). Either mode: V net
  of booked injected energy (setpoint jumps, testing injection, reference-port work P_ref)
  rises from its running minimum by more than the tolerance allows over that stretch (below;
  sampled: V at the sample instants). The first time and the largest excess are reported.
* ``consistent``: the audit closes with V non-increasing, but some precondition of THEORY's
  certificate is unmet (`monitor/preconditions.py`): true along this run, proven for nothing
  else.
* ``certified``: none of the above, every precondition met.

Stability (``stability``, with ``stability_evidence``), apart from the verdict: what the loop
did, not whether V certifies it.

* ``diverged``: the run ended early (as the verdict).
* ``unstable``: V net of booked energy over the last LATE_FRACTION of the run exceeds its
  minimum before then by UNSTABLE_GROWTH_REL of max|V| or more (a growth still there at the
  end, at least a doubling; a transient that decays again, such as Euler's energy error on a
  stiff spring in the first milliseconds, is not instability); or the run ends in a limit
  cycle at the torque limits (a joint clamped in >= LIMIT_CYCLE_SATURATED of the last
  LATE_FRACTION of the states, and V's swing over the last eighth >= LIMIT_CYCLE_DECAY of
  that over the eighth before); or a linearisation of this run's loop has rho > 1 (`decide`'s
  ``spectral_radius``, passed by a caller that holds one; the runner does not linearise, to
  keep a run cheap: `dualarm linearize --simulate` and `dualarm margin` print the linearised
  verdict beside the simulated runs' stability).
* ``stable``: none of that, and the tools settled (``converged_at_s``), or V's excess over its
  minimum at the end is below STABLE_DECAY of its largest excess (decayed, e.g. to a noise
  floor).
* ``unknown``: none of the above (a run too short to tell).

Tolerances and why:

* AUDIT_REL_TOL: RK4 is fourth order and the stencil too; at ks = 1e4, 1 ms the relative rms
  residual is ~1e-6 (benchmarks/bench_audit.py), so 1e-3 leaves three decades of margin yet
  catches unmodelled power of 0.1 % of the dissipation. Euler and implicitfast are first
  order: their residual is 2-4 % at 1 ms (MUJOCO_NOTES) and halves with dt, so 0.1. Sampled
  control makes the applied torque jump at each sample; the monitor keeps every stencil inside
  one hold interval, so sampled runs are audited at their integrator's accuracy too (RK4 at
  0.25 ms with a 500 Hz ZOH: ~1e-8). With fewer than four physics steps per control period no
  stencil fits: the per-period audit (below) is then the only one, with its own closure.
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
* COVERAGE_MIN = 0.95: a continuous run loses ~8 states per setpoint jump and none else
  (shipped scenarios: >= 0.999); sampled runs count every state of a period the discrete audit
  checked (1.0). Below 95 % the audit has not seen the run it would certify.
* Growth: V net of booked energy may rise from its running minimum (at j) to k by the sum
  over j..k of the dV/dt tolerance below times h, + GROWTH_REL_TOL * max|V|: the per-step
  tolerance integrated over the rise (a first-order integrator's own energy error makes V
  rise: PF with Euler or implicitfast at 1 ms by 1.5e-4 to 1.4e-3 of max|V|, which the
  stencil audit accepts step by step), plus a round-off floor; in sampled mode V at the
  sample instants, each period allowed the per-period tolerance below. GROWTH_REL_TOL
  = 1e-6: V is evaluated from the state, not integrated; RK4 runs rise by <= 2e-11 of their
  largest V (round-off at rest, every shipped RK4 scenario), so 1e-6 leaves four decades. The
  16 ms-delayed loop rises by 592 J against an allowance of ~20 J.
* Discrete certificate, per period j: dV_j - (booked setpoint energy) <= AUDIT_REL_TOL *
  (gross energy flow over the period) + POS_ABS_TOL_W * T + ROUNDOFF * max|V|, the continuous
  rule integrated over one period. Its closure, sum|dV_j - booked_j| / sum gross_j, uses
  right-endpoint sums (first order: 1.3e-3 to 5e-3 with RK4, 1.8e-2 with Euler at 1 ms,
  pp_hold); DISCRETE_CLOSURE_TOL = 0.05 leaves a factor 2.5 over the worst and still catches
  unmodelled power of 5 % of the flows. It is judged where no stencil fits (fewer than four
  physics steps per period); otherwise the stencil audit's own tolerance applies.
* UNSTABLE_GROWTH_REL = 0.5: a late rise of half the run's largest |V| is V at least
  doubling from its earlier minimum; sensor noise at rest rises by 7e-3 (realistic_sensor),
  the unstable 16 ms-delayed loop by 0.9.
* LATE_FRACTION = 0.25, LIMIT_CYCLE_SATURATED = 0.1, LIMIT_CYCLE_DECAY = 0.5 (as
  `linearize.compare`'s "saturated-oscillation", plus non-decay): the delayed unstable loop
  saturates in 99 % of its last quarter with a swing ratio of 0.75; stable runs never saturate
  late; a decaying transient that saturates has a ratio << 0.5.
* STABLE_DECAY = 1e-2: the loop is stable-by-evidence when V - min V at the end is below 1 %
  of max V - min V (realistic_sensor decays to its noise floor without settling).
* Convergence: tool speeds below 1e-3 m/s and 1e-2 rad/s and tool positions within 1e-3 m of
  their final values, from ``converged_at_s`` to the end of the run.

Streaming: every statistic and piece of evidence above is accumulated block by block
(`AuditStatistics`, monitor/statistics.py, with an `EvidenceStream`,
monitor/evidence_stream.py), so a run keeps bounded windows of its states; `decide` takes a
whole series (fed as one block) or the statistics a run accumulated, with bit-identical
results. The growth's round-off floor GROWTH_REL_TOL * max|V| is subtracted once from the
largest rise beyond its allowance (max|V| is known at the end only). A run that ends before
its planned length has no late-quarter growth and no limit-cycle swing ratio (its planned
last quarter never came): diverged runs are ``diverged`` whatever they are; for a Ctrl-C'd
run ``stability`` rests on convergence and decay only.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np

from dualarm_sim.controllers.measure import frames_into
from dualarm_sim.controllers.references import Setpoint
from dualarm_sim.monitor.energy_monitor import MonitorSeries
from dualarm_sim.monitor.evidence import DiscreteAudit, Growth, LimitCycle
from dualarm_sim.monitor.evidence_stream import EvidenceStream
from dualarm_sim.monitor.lyapunov import Geometry, LyapunovForm, potential
from dualarm_sim.monitor.preconditions import Precondition, Sampling, preconditions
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
COVERAGE_MIN = 0.95
GROWTH_REL_TOL = 1e-6
DISCRETE_CLOSURE_TOL = 0.05
UNSTABLE_GROWTH_REL = 0.5
LATE_FRACTION = 0.25
LIMIT_CYCLE_SATURATED = 0.1
LIMIT_CYCLE_DECAY = 0.5
STABLE_DECAY = 1e-2
VERDICTS = ("certified", "consistent", "indefinite", "violated", "inconclusive", "diverged")
STABILITIES = ("stable", "unstable", "diverged", "unknown")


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
    stability: str
    stability_evidence: str
    audited_fraction: float
    V_growth_J: float
    V_growth_rel: float
    late_saturated_fraction: float
    discrete_periods: int | None
    discrete_periods_increasing: int | None
    discrete_first_increase_s: float | None
    discrete_max_excess_J: float | None
    discrete_residual_rel: float | None
    preconditions: dict[str, bool]
    preconditions_unmet: str | None

    def as_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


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

    def U(qs: np.ndarray) -> np.ndarray:
        """U at each row of qs (m, nq): kinematics one by one, the potential vectorised
        (a per-point potential call cost ~10x the kinematics; a run's fixed cost)."""
        p, R = np.empty((len(qs), 2, 3)), np.empty((len(qs), 2, 3, 3))
        p_G, R_G = np.empty((len(qs), 3)), np.empty((len(qs), 3, 3))
        for n, q in enumerate(qs):
            data.qpos[:] = q
            mujoco.mj_kinematics(scene.model, data)
            frames_into(data, scene, p[n], R[n], p_G[n], R_G[n])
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


def stability(
    *,
    diverged: bool,
    growth: Growth,
    cycle: LimitCycle,
    V_range: tuple[float, float, float],
    converged_at_s: float | None,
    spectral_radius: float | None = None,
) -> tuple[str, str]:
    """(stability, evidence): what the loop did (module docstring, "Stability").

    ``V_range``: (min, max, last) of V over the run [J] (NaN: no states).
    ``spectral_radius``: of a linearisation computed for this run, or None.
    The evidence is one line naming every observation that decided it.
    """
    if diverged:
        return "diverged", "the run ended early"
    unstable = []
    if growth.late_rel >= UNSTABLE_GROWTH_REL:
        unstable.append(
            f"energy growth: V net of booked energy over the last {100 * LATE_FRACTION:.0f}% "
            f"exceeds its earlier minimum by {growth.late_rise_J:.3g} J "
            f"({growth.late_rel:.2g} of max|V|)"
        )
    if cycle.found:
        unstable.append(
            f"limit cycle at the torque limits: saturated in {100 * cycle.late_saturated:.0f}% "
            f"of the last {100 * LATE_FRACTION:.0f}%, V swing ratio {cycle.decay:.2g}"
        )
    if spectral_radius is not None and spectral_radius > 1.0:
        unstable.append(f"linearisation: spectral radius {spectral_radius:.6g} > 1")
    if unstable:
        return "unstable", "; ".join(unstable)
    if converged_at_s is not None:
        return "stable", f"settled at {converged_at_s:g} s, no lasting growth, no limit cycle"
    V_min, V_max, V_end = V_range
    top, end = V_max - V_min, V_end - V_min  # V's largest and last excess over its minimum
    if top > 0 and end <= STABLE_DECAY * top:
        return "stable", (
            f"V decayed to {end / top:.2g} of its largest excess over its "
            "minimum, no growth, no limit cycle (not settled)"
        )
    return "unknown", "neither settled nor decayed, and no growth or limit cycle seen"


def classify(
    *,
    diverged: bool,
    found: bool,
    positive_definite: bool,
    closed: bool,
    coverage: float,
    violated: bool,
    unmet: tuple[Precondition, ...],
) -> str:
    """The verdict from its ingredients, in the order of the module docstring."""
    if diverged:
        return "diverged"
    if found and not positive_definite:
        return "indefinite"
    if not found or not closed or not coverage >= COVERAGE_MIN:
        return "inconclusive"
    if violated:
        return "violated"
    return "consistent" if unmet else "certified"


def audit_statistics(
    integrator: str,
    h: float,
    *,
    n_planned: int | None = None,
    sampling: Sampling | None = None,
) -> AuditStatistics:
    """An empty accumulator of the statistics `decide` rests on, with this module's
    tolerances (feed it a run's rows block by block). ``n_planned``: the run's planned number
    of states (n_steps + 1), for the evidence (growth, limit cycle, discrete audit,
    coverage: monitor/evidence_stream.py); None: no evidence (the audit statistics only)."""
    evidence = None
    if n_planned is not None:
        evidence = EvidenceStream(
            h=h, n_planned=n_planned, late=LATE_FRACTION, floor_rel=GROWTH_REL_TOL,
            period_steps=None if sampling is None else sampling.period_steps,
            rel_tol=AUDIT_REL_TOL[integrator], abs_tol_W=POS_ABS_TOL_W, roundoff=ROUNDOFF,
        )  # fmt: skip
    return AuditStatistics(
        h=h,
        tol_rel=AUDIT_REL_TOL[integrator],
        pos_abs_tol=POS_ABS_TOL_W,
        roundoff=ROUNDOFF,
        converged_speed=CONVERGED_SPEED,
        converged_position=CONVERGED_POSITION,
        evidence=evidence,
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
    sampling: Sampling | None = None,
    spectral_radius: float | None = None,
) -> Verdict:
    """Compute the summary statistics and the verdict of a run's monitor series, or from
    the statistics accumulated over its blocks (`audit_statistics` with ``n_planned`` and
    ``sampling``, fed every row: the same numbers, bit for bit).

    ``sampling``: the digital controller's timing (None: continuous mode, the stencil audit
    and dV/dt <= 0; else the per-period audit, THEORY section 8). ``spectral_radius``: of a
    linearisation computed for this run, used as stability evidence (None: not computed).
    """
    h = float(scene.model.opt.timestep)
    tol_rel = AUDIT_REL_TOL[integrator]
    if isinstance(series, AuditStatistics):
        stats = series
    else:
        stats = audit_statistics(integrator, h, n_planned=len(series.t), sampling=sampling)
        stats.feed(series.fields, series.audited, series.speed, series.p_tool, series.saturated)
    stats.finish()
    if stats.tol_rel != tol_rel or stats.h != h:
        raise ValueError("statistics accumulated for another integrator or timestep")
    ev = stats.evidence
    if ev is None or (ev.P is None) != (sampling is None):
        raise ValueError("statistics accumulated without the evidence of this sampling mode")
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
    pd = bool(min_eig > PD_REL_TOL * max_eig)
    positive = stats.n_positive > 0
    cycle = ev.limit_cycle(min_saturated=LIMIT_CYCLE_SATURATED, min_decay=LIMIT_CYCLE_DECAY)
    vmax = stats.vmax if stats.n else 0.0
    disc: DiscreteAudit | None = None
    if sampling is None:
        # Continuous: V may rise by what the per-step dV/dt tolerance allows, integrated.
        growth = ev.growth(vmax)
    else:
        # Sampled: V is judged at the sample instants (inside a hold it may rise, THEORY 8),
        # each period allowed its per-period tolerance.
        disc, growth = ev.discrete(vmax)
    coverage = ev.coverage(None if disc is None else disc.periods)
    if disc is None or stats.n_audited:
        closed = bool(rel_rms <= tol_rel)  # the stencil audit, where stencils fit
    else:
        closed = bool(disc.residual_rel <= DISCRETE_CLOSURE_TOL)
    violated = positive if disc is None else disc.increasing > 0
    violated = violated or growth.excess_J > 0
    conditions = preconditions(
        strategy=form.strategy,
        kf=np.asarray(form.gains.kf),
        load_mass=scene.params.load_mass,
        load_mass_estimate=scene.params.load_mass_estimate,
        V_positive_definite=pd if found else None,
        saturated_steps=ev.saturated_steps(),
        joint_power_injection=float(form.gains.joint_power_injection),
        sampling=sampling,
    )
    unmet = tuple(c for c in conditions if not c.met)
    verdict = classify(
        diverged=diverged, found=found, positive_definite=pd, closed=closed,
        coverage=coverage, violated=violated, unmet=unmet,
    )  # fmt: skip
    V_range = (stats.V_min, stats.V_max, stats.V_end) if stats.n else (np.nan,) * 3
    stab, evidence = stability(
        diverged=diverged, growth=growth, cycle=cycle, V_range=V_range,
        converged_at_s=converged_at, spectral_radius=spectral_radius,
    )  # fmt: skip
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
        stability=stab,
        stability_evidence=evidence,
        audited_fraction=coverage,
        V_growth_J=growth.rise_J,
        V_growth_rel=growth.rel,
        late_saturated_fraction=cycle.late_saturated,
        discrete_periods=None if disc is None else disc.periods,
        discrete_periods_increasing=None if disc is None else disc.increasing,
        discrete_first_increase_s=None if disc is None else disc.first_increase_s,
        discrete_max_excess_J=None if disc is None else disc.max_excess_J,
        discrete_residual_rel=None if disc is None else disc.residual_rel,
        preconditions={c.name: c.met for c in conditions},
        preconditions_unmet="; ".join(f"{c.name}: {c.detail}" for c in unmet) or None,
    )
