"""The energy monitor: V, dV/dt, the power balance and the verdict (THEORY section 4).

Every run here goes through `runner.run` without sinks (nothing is recorded), into tmp_path.
Tolerances are stated per test; where a number was measured, the docstring says so.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from dualarm_sim.controllers.execution import control_callback
from dualarm_sim.monitor.energy_monitor import _STENCILS, MONITOR_FIELDS
from dualarm_sim.runner import run
from dualarm_sim.scenario import load_scenario

ZERO_GAINS = ["controller.kp=0", "controller.kv=0", "controller.kp_rot=0", "controller.kv_rot=0"]


def _run(tmp_path, name: str, *overrides: str):
    out = tmp_path / f"run{len(list(tmp_path.iterdir()))}"
    return run(load_scenario(name, list(overrides)), out_dir=out, keep_series=True)


def test_stencils_are_exact_for_quartics() -> None:
    """Each five-point stencil differentiates polynomials of degree <= 4 exactly (to round-off)
    at its audited sample: the scheme is fourth order, like RK4, and cannot hide its error."""
    h = 1e-3
    rng = np.random.default_rng(3)
    for _ in range(5):
        c = rng.normal(size=5)
        t = np.arange(5) * h
        f = np.polyval(c, t)
        df = np.polyval(np.polyder(c), t)
        for i, stencil in enumerate(_STENCILS):
            assert stencil @ f / (12 * h) == pytest.approx(df[i], rel=1e-9, abs=1e-9)


@pytest.mark.parametrize("name", ["pp_hold", "pf_hold"])
def test_hold_scenarios_are_certified(tmp_path, name) -> None:
    """pp_hold and pf_hold: V positive definite, non-increasing, and the audit closes.

    Measured at RK4, 1 ms, ks = 1e4: audit_residual_rel_rms 5.1e-6 (pp_hold) and 2.4e-7
    (pf_hold); the issue's bound for PP is 1e-5. MuJoCo's own energies agree with the
    monitor's kinetic and spring terms to ~1e-11 relative (bound 1e-9).
    """
    s = _run(tmp_path, name, "run.duration=3").summary  # pf_hold settles at ~2.05 s
    assert s["verdict"] == "certified", s
    assert s["audit_residual_rel_rms"] <= 1e-5
    assert s["V_hessian_min_eig"] > 0
    assert s["mujoco_energy_mismatch"] < 1e-9
    assert s["V_end"] < s["V0"]
    assert s["converged_at_s"] is not None


def test_pf_dVdt_equals_the_predicted_leader_dissipation(tmp_path) -> None:
    """PF with scalar gains: the measured dV/dt is -xd1^T Kv xd1 (paper (4.59) with THEORY's
    V) at every audited step, to 1e-5 of the largest dissipation (RK4 truncation at 1 ms)."""
    result = _run(tmp_path, "pf_force_step", "run.duration=2")
    f = result.monitor.series().fields
    audited = result.monitor.series().audited
    scale = np.max(np.abs(f["dVdt_predicted"]))
    assert scale > 1e-3  # the run moves: the check is not vacuous
    err = np.abs(f["dVdt"] - f["dVdt_predicted"])[audited]
    assert np.max(err) <= 1e-5 * scale
    assert np.all(f["P_known"] == 0.0)


def test_zero_gains_conserve_V_to_integrator_accuracy(tmp_path) -> None:
    """All gains and damping zero: V (kinetic + spring) is conserved. RK4 at 1 ms drifts
    2.4e-6 of V0 over 1 s (bound 1e-5); Euler drifts ~2.3e-2 and halves with dt (first order:
    ratio within [1.7, 2.3]). With nothing pinning the arms V is not positive definite, and the
    verdict says so (`indefinite`) rather than certifying."""
    rk4 = _run(tmp_path, "pp_hold", *ZERO_GAINS, "run.duration=1")
    V = rk4.monitor.series().fields["V"]
    assert (V.max() - V.min()) / V[0] < 1e-5
    assert rk4.summary["verdict"] == "indefinite"
    drifts = []
    for dt in (1e-3, 5e-4):
        euler = _run(
            tmp_path, "pp_hold", *ZERO_GAINS, "run.duration=1", "model.integrator=Euler",
            f"model.timestep={dt}",
        )  # fmt: skip
        V = euler.monitor.series().fields["V"]
        drifts.append((V.max() - V.min()) / V[0])
    assert drifts[0] > 100 * 1e-5
    assert 1.7 < drifts[0] / drifts[1] < 2.3


def test_euler_residual_converges_at_first_order(tmp_path) -> None:
    """Euler's power-balance residual halves with dt (measured 2.5e-2, 1.2e-2, 6.1e-3 at 1,
    0.5, 0.25 ms: benchmarks/bench_audit.py); RK4's falls ~16x (fourth order). Ratios are
    asserted with margins that still tell first from second order and fourth from third."""
    rms = {}
    for integrator in ("Euler", "RK4"):
        for dt in (1e-3, 5e-4):
            s = _run(
                tmp_path, "pp_hold", "run.duration=1", f"model.integrator={integrator}",
                f"model.timestep={dt}",
            ).summary  # fmt: skip
            rms[integrator, dt] = s["audit_residual_rel_rms"]
    assert 1.7 < rms["Euler", 1e-3] / rms["Euler", 5e-4] < 2.3
    assert rms["RK4", 1e-3] / rms["RK4", 5e-4] > 10


def test_wrong_gravity_model_is_inconclusive_and_the_residual_is_the_missing_power(
    tmp_path,
) -> None:
    """Gravity compensation with a 1.5 kg estimate of the 2 kg load: the audit cannot close,
    and the residual is exactly the unmodelled gravity power qd^T (g_used - g_true) =
    (r - 1) qd^T g_load with r = 1.5/2 and g_load the load's gravity torque. Least-squares ratio
    residual / expected within 1e-3 of 1 (measured 1.0000x; the issue quotes -1.00004 for the
    opposite sign convention qd^T (g_true - g_used))."""
    result = _run(tmp_path, "pp_hold", "controller.load_mass_estimate=1.5", "run.duration=1.5")
    assert result.summary["verdict"] == "inconclusive"
    mon = result.monitor
    model = result.setup.scene.model
    load = result.setup.scene.load_body
    r = 1.5 / 2.0
    scratch = mujoco.MjData(model)
    series = mon.series()
    idx = np.flatnonzero(series.audited)[::10]
    expected = np.empty(idx.size)
    jacp = np.empty((3, model.nv))
    for n, k in enumerate(idx):
        scratch.qpos[:] = mon.qpos[k]
        mujoco.mj_kinematics(model, scratch)
        mujoco.mj_comPos(model, scratch)
        mujoco.mj_jacBodyCom(model, scratch, jacp, None, load)
        g_load = -jacp.T @ (model.body_mass[load] * model.opt.gravity)  # bias-force sign
        expected[n] = (r - 1.0) * mon.qvel[k] @ g_load
    residual = series.fields["residual"][idx]
    ratio = float(residual @ expected / (expected @ expected))
    assert ratio == pytest.approx(1.0, abs=1e-3)
    assert np.max(np.abs(residual - expected)) < 1e-3 * np.max(np.abs(expected))


def test_injected_negative_damping_is_violated(tmp_path) -> None:
    """Negative damping (testing.joint_power_injection) pumps energy in: booked as a known
    term, so the audit closes and the positive dV/dt is reported as `violated` (or the run
    diverges). Never `certified`."""
    s = _run(tmp_path, "pp_hold", "testing.joint_power_injection=30", "run.duration=1").summary
    assert s["verdict"] in ("violated", "diverged"), s
    if s["verdict"] == "violated":
        assert s["first_violation_s"] is not None and s["max_violation_W"] > 0
        assert s["frac_steps_dVdt_positive"] > 0


def test_joint_damping_is_a_known_power_term(tmp_path) -> None:
    """Joint damping 2 N m s/rad: P_joint_damping = -qd^T B qd carries a sizeable share of the
    dissipation and the audit still closes at RK4 accuracy (rel rms <= 1e-5)."""
    result = _run(tmp_path, "pp_hold", "model.joint_damping=2", "run.duration=1.5")
    f = result.monitor.series().fields
    assert np.max(np.abs(f["P_joint_damping"])) > 0.05 * np.max(np.abs(f["dVdt_predicted"]))
    assert result.summary["audit_residual_rel_rms"] <= 1e-5
    assert result.summary["verdict"] == "certified"


def test_setpoint_jump_is_booked_and_kept_out_of_the_audit(tmp_path) -> None:
    """pp_step moves both targets 5 cm at t = 1 s: V jumps by 1/2 kp |offset|^2 per arm
    (= 2.5 J at kp = 1000 N/m: V is at rest at home before the step). P_setpoint * h equals
    that jump to 1e-6 relative, stencils that straddle the jump are not audited, and the audit
    still closes elsewhere (rel rms <= 1e-5)."""
    result = _run(tmp_path, "pp_step", "run.duration=1.5")
    mon = result.monitor
    f, audited = mon.series().fields, mon.series().audited
    jump = np.flatnonzero(f["P_setpoint"])
    assert jump.tolist() == [1000]
    assert f["P_setpoint"][1000] * mon.h == pytest.approx(2 * 0.5 * 1000 * 0.05**2, rel=1e-6)
    assert result.summary["setpoint_jumps"] == [{"t_s": 1.0, "dV_J": pytest.approx(2.5, rel=1e-6)}]
    # Unaudited: the stencils centred on 998..1001, whose windows hold states of both
    # segments (a window starting at the jump state 1000 lies wholly in the new dynamics).
    assert (990 + np.flatnonzero(~audited[990:1010])).tolist() == [998, 999, 1000, 1001]
    assert result.summary["audit_residual_rel_rms"] <= 1e-5


def test_sampled_hold_intervals_audit_at_rk4_accuracy(tmp_path) -> None:
    """sampled_delay (RK4, 0.25 ms physics, 500 Hz ZOH, 2 ms delay): every stencil stays
    inside one hold interval, the zero-order-hold power qd^T (tau_held - tau_law) is booked,
    and the audit closes to ~1e-8 (bound 1e-6). The held torque differs from the law, so
    P_sampling is far from zero."""
    result = _run(tmp_path, "sampled_delay", "run.duration=1")
    f = result.monitor.series().fields
    assert result.summary["audit_residual_rel_rms"] < 1e-6
    assert np.max(np.abs(f["P_sampling"])) > 1e-2 * np.max(np.abs(f["dVdt_predicted"]))


def test_anisotropic_force_gain_is_not_certified(tmp_path) -> None:
    """THEORY 4: PF's certificate needs one isotropic kf. With kf = [3, 0.5, 0.5] the monitor
    still evaluates the same V (with the mean kf) and reports that it does not describe the
    run, instead of switching to a formula that would pass."""
    s = _run(tmp_path, "pf_hold", "controller.kf=[3.0, 0.5, 0.5]", "run.duration=2").summary
    assert s["verdict"] != "certified"


def test_monitor_does_not_perturb_the_physics(tmp_path) -> None:
    """The monitor only reads a copy of the state: the runner's final state is bit-identical
    to a bare loop of mj_step with the same controller installed."""
    result = _run(tmp_path, "pp_squeeze", "run.duration=0.3")
    setup = result.setup
    from dualarm_sim.build import setup_run

    bare = setup_run(setup.scenario)
    with control_callback(bare.controller):
        for k in range(bare.n_steps):
            bare.controller.set_time(k * bare.scene.model.opt.timestep)
            mujoco.mj_step(bare.scene.model, bare.data)
    np.testing.assert_array_equal(bare.data.qpos, result.setup.data.qpos)
    np.testing.assert_array_equal(bare.data.qvel, result.setup.data.qvel)


def test_monitor_rows_follow_the_declared_layout(tmp_path) -> None:
    """/monitor rows carry MONITOR_FIELDS in order; 'audited' is the 0/1 flag."""
    result = _run(tmp_path, "pp_hold", "run.duration=0.1")
    mon = result.monitor
    rows = mon.monitor_rows(range(0, mon.n_observed))
    assert rows.shape == (101, sum(w for _, w in MONITOR_FIELDS))
    names = [n for n, _ in MONITOR_FIELDS]
    np.testing.assert_array_equal(rows[:, names.index("V")], mon.series().fields["V"])
    assert set(np.unique(rows[:, names.index("audited")])) <= {0.0, 1.0}
