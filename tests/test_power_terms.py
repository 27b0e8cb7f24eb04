"""Every booked power term of the audit (THEORY section 4), in both strategies, on a run whose
audit closes; each term checked per state against its own formula, recomputed here from the
run's states with MuJoCo, and with the arm weights written out (PF: 1/(1+kf) on the
follower's kinetic energy, PP: 1 on both).

The weight check: had the monitor booked the term with the follower's weight wrong (PF
without its 1/(1+kf), PP with it), the residual would carry the difference; each case asserts
that the audit would then NOT close (relative rms residual above the integrator's tolerance,
the `inconclusive` verdict), so a wrong weight cannot pass this suite.
"""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np
import pytest

from dualarm_sim.monitor.verdict import AUDIT_REL_TOL, POS_ABS_TOL_W, ROUNDOFF
from dualarm_sim.runner import RunResult, run
from dualarm_sim.scenario import load_scenario

BOTH_MOVE = ["initial.follower_qvel=[-0.3, 0.3, -0.3, 0.2, 0.0, 0.0]"]
SATURATE = [
    "model.torque_limit_scale=0.3",
    "initial.leader_qvel=[2.0, -2.0, 2.0, 0.0, 0.0, 0.0]",
    "initial.follower_qvel=[-2.0, 2.0, -2.0, 0.0, 0.0, 0.0]",
]
SAMPLED = ["controller.mode=sampled", "controller.rate_hz=500", "model.timestep=0.00025"]

# (term, scenario, overrides); every run lasts 1 s (0.6 s for the 0.25 ms sampled runs).
CASES = [
    ("P_joint_damping", "pp_hold", ["model.joint_damping=2", *BOTH_MOVE]),
    ("P_joint_damping", "pf_hold", ["model.joint_damping=2", *BOTH_MOVE]),
    ("P_follower_damping", "pf_hold", ["controller.follower_kv=30", "controller.follower_kv_rot=1",
                                       *BOTH_MOVE]),
    ("P_injected", "pp_hold", ["testing.joint_power_injection=1", *BOTH_MOVE]),
    ("P_injected", "pf_hold", ["testing.joint_power_injection=1", *BOTH_MOVE]),
    ("P_saturation", "pp_hold", SATURATE),
    ("P_saturation", "pf_hold", SATURATE),
    ("P_sampling", "pp_hold", [*SAMPLED, *BOTH_MOVE]),
    ("P_sampling", "pf_hold", [*SAMPLED, *BOTH_MOVE]),
]  # fmt: skip


def _per_state(result: RunResult) -> dict[str, np.ndarray]:
    """Recomputed from the run's states (n = states): qd (n, 12), the tool twists J qd
    (n, 2, 6), the gravity compensation (n, 12) and the law's joint torque J^T W (n, 12)."""
    mon, scene = result.monitor, result.setup.scene
    model, n = scene.model, mon.n_observed
    data = mujoco.MjData(model)
    sites = (scene.leader.tool_site, scene.follower.tool_site)
    twist, gravcomp, tau_law = np.empty((n, 2, 6)), np.empty((n, model.nv)), np.empty((n, model.nv))
    J = np.empty((6, model.nv))
    for k in range(n):
        data.qpos[:], data.qvel[:] = mon.qpos[k], mon.qvel[k]
        mujoco.mj_forward(model, data)
        gravcomp[k] = data.qfrc_gravcomp
        tau_law[k] = 0.0
        for i, site in enumerate(sites):
            mujoco.mj_jacSite(model, data, J[:3], J[3:], site)
            twist[k, i] = J @ mon.qvel[k]
            tau_law[k] += J.T @ mon.W[k, i]
    return {"qd": mon.qvel[:n], "twist": twist, "gravcomp": gravcomp, "tau_law": tau_law}


def _term(term: str, result: RunResult, s: dict[str, np.ndarray], w_follower: float):
    """The power term [W] per state (n,) by its formula, with the follower weighted by
    ``w_follower`` and the leader by 1."""
    sc, scene = result.setup.scenario, result.setup.scene
    w = np.zeros(scene.model.nv)
    w[scene.leader.dof_adr], w[scene.follower.dof_adr] = 1.0, w_follower
    qd = s["qd"]
    c = sc.testing.joint_power_injection
    if term == "P_joint_damping":  # -qd^T B qd, B = joint_damping on every joint
        return -sc.model.joint_damping * np.sum(w * qd * qd, axis=1)
    if term == "P_injected":  # the test-only joint torque c qd: power c |qd|^2
        return c * np.sum(w * qd * qd, axis=1)
    if term == "P_follower_damping":  # the follower's -Kv2 xd2: power -xd2^T Kv2 xd2
        v2 = s["twist"][:, 1]
        kv, kv_rot = sc.controller.follower_kv, sc.controller.follower_kv_rot
        return -w_follower * (kv * np.sum(v2[:, :3] ** 2, 1) + kv_rot * np.sum(v2[:, 3:] ** 2, 1))
    tau_cmd = s["tau_law"] + c * qd
    if term == "P_saturation":  # qd^T (clamped - commanded), commanded incl. gravity comp.
        total = tau_cmd + s["gravcomp"]
        limit = np.concatenate([arm.torque_limit for arm in scene.arms])
        clamped = np.clip(total, -limit, limit)
        # the monitor's applied torque, to round-off (1e-9 of the largest torque)
        tau = result.monitor.tau[: len(qd)]
        np.testing.assert_allclose(clamped, tau, rtol=0, atol=1e-9 * np.max(np.abs(tau)))
        return np.sum(w * qd * (clamped - total), axis=1)
    if term == "P_sampling":  # qd^T (tau_held - tau_law(x)); nothing saturates in these runs
        assert result.summary["saturated_steps"] == 0
        held = result.monitor.tau[: len(qd)] - s["gravcomp"]
        return np.sum(w * qd * (held - tau_cmd), axis=1)
    raise AssertionError(term)


def _rel_rms(result: RunResult, residual: np.ndarray, known: np.ndarray) -> float:
    """The verdict's audit_residual_rel_rms for a given residual and booked known power."""
    series = result.monitor.series()
    f, aud = series.fields, series.audited
    scale = np.abs(f["dVdt_predicted"]) + np.abs(known) + np.abs(f["dKdt"])
    floor = POS_ABS_TOL_W + ROUNDOFF * float(np.max(np.abs(f["V"]))) / result.monitor.h
    return float(
        np.sqrt(np.mean(residual[aud] ** 2)) / max(np.sqrt(np.mean(scale[aud] ** 2)), floor)
    )


@pytest.mark.parametrize(
    ("term", "name", "overrides"), CASES, ids=[f"{c[1][:2]}-{c[0]}" for c in CASES]
)
def test_power_term_matches_its_formula_and_only_the_right_weight_closes_the_audit(
    tmp_path: Path, term: str, name: str, overrides: list[str]
) -> None:
    duration = 0.6 if "controller.mode=sampled" in overrides else 1.0
    scenario = load_scenario(name, [*overrides, f"run.duration={duration}"])
    assert scenario.controller.kf == (1.0, 1.0, 1.0)  # so PF's follower weight is 1/2
    result = run(scenario, out_dir=tmp_path / "run", keep_series=True)
    summary, series = result.summary, result.monitor.series()
    f = series.fields
    tol = AUDIT_REL_TOL[scenario.model.integrator]
    # The audit closes (the verdict may still be `violated`: injected power raises V; or
    # `consistent`: injection and saturation are unmet preconditions of the certificate).
    assert summary["audit_residual_rel_rms"] <= tol, summary
    assert summary["verdict"] in ("certified", "consistent", "violated"), summary

    s = _per_state(result)
    pf = scenario.controller.strategy == "pf"
    right, wrong = (0.5, 1.0) if pf else (1.0, 0.5)
    P = _term(term, result, s, right)
    # Exercised: the term carries a sizeable share of the power flows.
    assert np.max(np.abs(P)) > 0.02 * np.max(np.abs(f["dVdt_predicted"]))
    # Per state, the booked term is its formula (same quantities, other arithmetic order:
    # round-off, 1e-9 of the term's largest value).
    np.testing.assert_allclose(f[term], P, rtol=0, atol=1e-9 * np.max(np.abs(P)))
    # The rel rms recomputed here is the summary's (so the next assertion tests the verdict's
    # own statistic), to round-off.
    rel = _rel_rms(result, f["residual"], f["P_known"])
    assert rel == pytest.approx(summary["audit_residual_rel_rms"], rel=1e-9)
    # Booked with the wrong follower weight, the audit would not close.
    P_wrong = _term(term, result, s, wrong)
    rel_wrong = _rel_rms(result, f["residual"] + P - P_wrong, f["P_known"] - P + P_wrong)
    assert rel_wrong > tol, (rel_wrong, tol)
