"""Executable claims of the paper (seed/dual_arm_stability_paper.txt, corrected by THEORY.md).

One test per claim, named after the paper's equation. The first four check what the paper
proves for its ideal continuous-time model; the rest check limits the paper does not state,
and expect the energy monitor to *report* the failure (diverged, violated, inconclusive,
indefinite) rather than certify it. Every number quoted in a docstring was measured on this
testbed (MuJoCo 4.0.1, RK4 at 1 ms unless said otherwise).

Sign convention: ``final_internal_force_N`` is the sensed force F_s = ks d projected on the
load axis u (leader to follower), positive when the load is squeezed.
"""

from __future__ import annotations

import itertools
from pathlib import Path

import mujoco
import numpy as np
import pytest

from dualarm_sim.build import setup_run
from dualarm_sim.monitor.lyapunov import LyapunovForm
from dualarm_sim.monitor.verdict import potential_hessian
from dualarm_sim.opspace import operational_space
from dualarm_sim.recording import read_run
from dualarm_sim.runner import RunResult, run
from dualarm_sim.scenario import load_scenario
from dualarm_sim.sinks import make_recorder

SAMPLED = 'controller.mode="sampled"'


def simulate(out: Path, name: str, *overrides: str, record: bool = False) -> RunResult:
    """Run a shipped scenario with overrides into directory `out` (run.mcap if `record`)."""
    scenario = load_scenario(name, list(overrides))
    sinks = (lambda setup, d: make_recorder(setup, d, rerun="off")) if record else None
    return run(scenario, out_dir=out, sinks=sinks, keep_series=True)


def paper_dissipation(result: RunResult, arms: tuple[int, ...]) -> np.ndarray:
    """-sum_i xd_i^T Kv xd_i (incl. kv_rot |w_i|^2) recomputed here from the tool speeds the
    monitor logged, for isotropic Kv: independent of the monitor's own formula."""
    g = result.setup.controller.gains
    assert np.all(g.kv == g.kv[0]), "isotropic Kv expected"
    speed = result.monitor.series().speed
    return -sum(g.kv[0] * speed[:, i, 0] ** 2 + g.kv_rot * speed[:, i, 1] ** 2 for i in arms)


def check_dissipation_law(result: RunResult, arms: tuple[int, ...]) -> dict[str, float]:
    """Common part of the (4.46) and (4.59) tests; returns the measured figures."""
    s = result.summary
    f = result.monitor.series().fields
    h = result.monitor.h
    assert s["status"] == "completed"
    assert s["verdict"] == "certified", s
    assert s["first_violation_s"] is None and s["max_violation_W"] == 0.0
    assert s["audit_residual_rel_rms"] <= 1e-5, s["audit_residual_rel_rms"]
    predicted = paper_dissipation(result, arms)
    np.testing.assert_allclose(f["dVdt_predicted"], predicted, rtol=1e-9, atol=1e-15)
    assert predicted.max() <= 0.0
    # Nothing else is in the power balance here (no joint damping, saturation, injection).
    assert np.max(np.abs(f["P_known"])) == 0.0
    # Measured dV/dt, independently: second-order central differences of the logged V.
    dV = np.gradient(f["V"], h)[2:-2]
    ref = predicted[2:-2]
    central_rel_rms = float(np.sqrt(np.mean((dV - ref) ** 2) / np.mean(ref**2)))
    assert central_rel_rms < 2e-3  # O(h^2) of the central difference, not of the physics
    # V never increases (beyond round-off of V itself).
    assert np.max(np.diff(f["V"])) <= 1e-10 * f["V"][0]
    return {"central_rel_rms": central_rel_rms, "V0": float(f["V"][0])}


# ------------------------------------------------------------------ runs shared by tests
@pytest.fixture(scope="module")
def pp_squeeze(tmp_path_factory: pytest.TempPathFactory) -> RunResult:
    """pp_squeeze as shipped: PP, RK4, 1 ms, ks 1e4, kp 1e3, 1 cm mismatch, 4 s."""
    return simulate(tmp_path_factory.mktemp("pp_squeeze"), "pp_squeeze")


@pytest.fixture(scope="module")
def pf_force(tmp_path_factory: pytest.TempPathFactory) -> RunResult:
    """PF: pf_hold with kf = 3, F_d = 8 N (F* = 6 N), RK4, 1 ms, ks 1e4, 4 s."""
    out = tmp_path_factory.mktemp("pf_force")
    return simulate(out, "pf_hold", "controller.kf=3.0", "controller.force_desired=8.0")


# ----------------------------------------------------------------- what the paper proves
def test_pp_dVdt_4_46(pp_squeeze: RunResult) -> None:
    """Paper (4.46): under PP control dV/dt = -xd1^T Kv xd1 - xd2^T Kv xd2 <= 0.

    On pp_squeeze (RK4, 1 ms, ks = 1e4 N/m, 4 s) the monitor's dVdt_predicted is (4.46)
    recomputed from the tool speeds (to 1e-9), the measured dV/dt matches it with
    audit_residual_rel_rms = 1.5e-6 (<= 1e-5; rel max 1.8e-5), no audited step exceeds the
    tolerance (verdict certified), an independent central difference of V agrees to 1e-4
    relative rms (its own O(h^2) error) and V never increases.
    """
    check_dissipation_law(pp_squeeze, arms=(0, 1))


def test_pf_dVdt_4_59(pf_force: RunResult) -> None:
    """Paper (4.59): under PF control (scalar kf) dV/dt = -xd1^T Kv xd1 <= 0, with V of
    THEORY section 4 (paper (4.55) with the physical spring and the -F*^T p_g term).

    pf_hold with kf = 3, F_d = 8 N (RK4, 1 ms, ks = 1e4 N/m, 4 s): audit_residual_rel_rms
    = 8.3e-7 (rel max 2.0e-6), verdict certified, central difference of V within 3e-4 of
    (4.59), V never increases.
    """
    check_dissipation_law(pf_force, arms=(0,))


def test_convergence_section5(pp_squeeze: RunResult, pf_force: RunResult) -> None:
    """THEORY section 5 (the paper's "asymptotically stable" after (4.46) and (4.59)):
    the runs settle (converged_at_s is not None) at the predicted equilibria.

    PP squeeze: |F_int| = ks kp delta / (kp + 2 ks) = 1e4 * 1e3 * 0.01 / 2.1e4 = 4.761905 N;
    measured 4.761901 N (rel error 7.5e-7), settled at 1.18 s.
    PF: force-P control leaves a steady-state error, F = kf/(1 + kf) F_d = 3/4 * 8 = 6 N;
    measured 5.999987 N (rel error 2.2e-6), settled at 1.41 s.
    """
    c = pp_squeeze.setup.scenario
    ks, kp, delta = c.model.ks, c.controller.kp[0], c.targets.squeeze
    expected_pp = ks * kp * delta / (kp + 2 * ks)
    s = pp_squeeze.summary
    assert s["converged_at_s"] is not None
    assert s["final_internal_force_N"] == pytest.approx(expected_pp, rel=1e-5)
    # The sensed force is along the load axis: the squeeze is purely internal.
    assert np.linalg.norm(s["final_sensor_force_N"]) == pytest.approx(expected_pp, rel=1e-5)

    c = pf_force.setup.scenario
    kf, F_d = c.controller.kf[0], c.controller.force_desired
    expected_pf = kf / (1 + kf) * F_d
    s = pf_force.summary
    assert s["converged_at_s"] is not None
    assert s["final_internal_force_N"] == pytest.approx(expected_pf, rel=1e-5)
    assert np.linalg.norm(s["final_sensor_force_N"]) == pytest.approx(expected_pf, rel=1e-5)


def test_skew_symmetry_replaces_4_40() -> None:
    """The proof needs y^T (Lambda_dot/2 - mu) y = 0 for all y (skew-symmetry, THEORY
    section 2), not the paper's (4.40) "D_dot/2 - H = 0", which is false.

    At a generic state (home + uniform(-0.2, 0.2) rad, qd uniform(-1, 1) rad/s, seed 0),
    Lambda_dot by central differences along qd (step 1e-6 s): the symmetric part of
    S = Lambda_dot/2 - mu is 3e-10 (leader) / 1e-9 (follower) of |S|, and |y^T S y| <=
    1e-9 |S| |y|^2 for 100 random y; but |S| is 13.0 (leader) and 7.8 (follower), 36 % and
    30 % of |Lambda_dot|: the matrix itself is far from zero. Also MuJoCo's bias force equals
    the Christoffel C qd + g to 3e-11 relative.
    """
    setup = setup_run(load_scenario("pp_hold"))
    model = setup.scene.model
    rng = np.random.default_rng(0)
    data = mujoco.MjData(model)
    data.qpos[:] = setup.data.qpos + rng.uniform(-0.2, 0.2, model.nq)
    data.qvel[:] = rng.uniform(-1.0, 1.0, model.nv)
    mujoco.mj_fwdPosition(model, data)
    mujoco.mj_fwdVelocity(model, data)
    eps = 1e-6  # [s]
    for arm in setup.scene.arms:
        opsp = operational_space(model, data, arm, with_coriolis=True)
        assert opsp.mu is not None and opsp.C is not None
        lambdas = []
        for sign in (1.0, -1.0):
            moved = mujoco.MjData(model)
            moved.qpos[:] = data.qpos
            mujoco.mj_integratePos(model, moved.qpos, data.qvel, sign * eps)
            mujoco.mj_fwdPosition(model, moved)
            lambdas.append(operational_space(model, moved, arm).Lambda)
        Lambda_dot = (lambdas[0] - lambdas[1]) / (2 * eps)
        S = Lambda_dot / 2 - opsp.mu
        norm = np.linalg.norm(S)
        assert np.linalg.norm(S + S.T) / 2 <= 1e-6 * norm, arm.name
        ys = rng.normal(size=(100, 6))
        quad = np.einsum("ni,ij,nj->n", ys, S, ys)
        assert np.max(np.abs(quad) / np.sum(ys**2, axis=1)) <= 1e-6 * norm, arm.name
        # (4.40) claims S = 0: it is not, by a wide margin.
        assert norm >= 0.1 * np.linalg.norm(Lambda_dot), arm.name
        # MuJoCo's bias force is the Christoffel C qd plus gravity.
        qd = data.qvel[arm.dof_adr]
        bias = data.qfrc_bias[arm.dof_adr]
        np.testing.assert_allclose(opsp.C @ qd + opsp.g, bias, atol=1e-8 * np.abs(bias).max())


# ----------------------------------------------------- limits the paper does not state
@pytest.mark.parametrize(
    ("name", "overrides", "expected", "measured"),
    [
        ("pf_hold", ["model.ks=1e7", 'model.integrator="RK4"'], "diverged", "0.011 s"),
        ("pp_hold", ["model.ks=1e7", 'model.integrator="RK4"'], "diverged", "0.009 s"),
        ("pf_hold", ["model.ks=5e6", 'model.integrator="Euler"'], "diverged", "0.010 s"),
        ("pf_hold", ["model.ks=2.5e6", 'model.integrator="Euler"'], "violated", "first 0.001 s"),
    ],
    ids=["pf-ks1e7-rk4", "pp-ks1e7-rk4", "pf-ks5e6-euler", "pf-ks2.5e6-euler"],
)
def test_stiff_sensor_coarse_step_4_46_4_59(
    name: str, overrides: list[str], expected: str, measured: str, tmp_path: Path
) -> None:
    """(4.46)/(4.59) "always stable" is a continuous-time claim: a real F/T sensor stiffness
    with a 1 ms step breaks it, and the monitor says so.

    Measured (kr = 2000 N m/rad, dt = 1 ms, 0.5 s): ks = 1e7 diverges (runaway joint speed)
    at 0.011 s (PF, first violation 0.006 s) / 0.009 s (PP) with RK4, at 0.006 s / 0.004 s
    with Euler; ks = 5e6 with Euler diverges at 0.010 s (PF); ks = 2.5e6 with Euler is
    violated at 0.001 s (a single step, 1.1e-3 W over tolerance). Outside the expected set:
    ks = 1e6 with Euler is certified for PF (residual 0.013 < Euler's 0.1) and inconclusive
    for PP (residual 0.97, although dV/dt reaches +13.5 W: the verdict ranks inconclusive
    before violated); with RK4 at 1 ms, ks = 1e6-3e6 is certified for PF (residual 7e-5 to
    2e-4) and inconclusive for PP (3e-2); ks = 5e6 PF is mislabelled indefinite (see
    test_stiff_sensor_V_stays_definite_4_59). pf_stiff_sensor (ks = 1e6 at 0.2 ms) is
    certified.
    """
    result = simulate(
        tmp_path, name, *overrides, "model.kr=2000", "model.timestep=0.001", "run.duration=0.5"
    )
    s = result.summary
    assert s["verdict"] == expected, (measured, s)
    if expected == "diverged":
        assert s["status"] == "diverged" and s["diverged_at_s"] < 0.05
    else:
        assert s["first_violation_s"] is not None and s["max_violation_W"] > 0.0


@pytest.mark.parametrize(
    ("name", "overrides", "expected"),
    [
        ("pp_hold", ["controller.rate_hz=50"], "violated"),
        ("pf_hold", ["controller.rate_hz=100"], "violated"),
        ("pp_hold", ["controller.rate_hz=50", "controller.delay_ms=20"], "diverged"),
        pytest.param(
            "pp_hold",
            ["controller.rate_hz=100", "controller.delay_ms=10"],
            "violated",
        ),
    ],
    ids=["pp-50Hz", "pf-100Hz", "pp-50Hz-20ms", "pp-100Hz-10ms"],
)
def test_sampled_controller_4_46_4_59(
    name: str, overrides: list[str], expected: str, tmp_path: Path
) -> None:
    """(4.46)/(4.59) assume the law acts continuously. Sampled with a zero-order hold (and
    delay), the held torque injects energy and the monitor reports it.

    Measured (RK4, 1 ms, 1 s): PP at 50 Hz is violated from 0.48 s (max dV/dt +0.014 W;
    at 100 Hz it is still certified); PF at 100 Hz is violated from 0.016 s (+0.023 W);
    PP at 50 Hz with a 20 ms delay diverges at 0.75 s, first violation at 0.055 s.
    """
    result = simulate(tmp_path, name, SAMPLED, *overrides, "run.duration=1.0")
    s = result.summary
    assert s["verdict"] == expected, s
    assert s["first_violation_s"] is not None and s["max_dVdt"] > 0.0
    if expected == "diverged":
        assert s["first_violation_s"] < s["diverged_at_s"]


def test_stiff_sensor_V_stays_definite_4_59(tmp_path: Path) -> None:
    """The PF V's potential is positive definite for any sensor stiffness without compression
    beyond kp_rot / L (THEORY section 4); a stiff sensor only adds stiff directions.

    Measured (pf_hold, ks = 5e6 N/m, kr = 2000, RK4, 1 ms, 0.5 s): the audit closes (residual
    2.1e-4 <= 1e-3), no violation, Newton converged (|grad| 1.8e-6), Hessian eigenvalues
    +4.07 ... 6.27e6: positive definite, so the verdict is certified (the definiteness
    threshold is 1e-8 of the largest eigenvalue, the finite-difference Hessian's accuracy).
    """
    result = simulate(tmp_path, "pf_hold", "model.ks=5e6", "model.kr=2000", "run.duration=0.5")
    s = result.summary
    assert s["V_hessian_min_eig"] > 1.0  # clearly positive: what the monitor itself measured
    assert s["audit_residual_rel_rms"] <= s["audit_tolerance"] and s["first_violation_s"] is None
    assert s["verdict"] == "certified", s


def test_wrong_gravity_compensation_4_12(tmp_path: Path) -> None:
    """(4.12)-(4.13) and (4.47) compensate gravity exactly (the G terms). With a wrong load
    mass in the model (controller.load_mass_estimate = 1.5 kg for a 2 kg load) V no longer
    describes the run: the verdict is inconclusive, and the residual is exactly the power of
    the missing gravity torque, residual = -qd^T (g_true - g_used), with
    g_true - g_used = (1 - 1.5/2) * J_com,load^T m_load g recomputed here from the recorded
    states (run.mcap) and mj_jacBodyCom.

    Measured on pp_hold (kick, 1 s): audit_residual_rel_rms 0.21 (tolerance 1e-3);
    least-squares ratio residual / (qd^T dg) = -0.999999, misfit 1.3e-5 relative rms
    (pf_hold: ratio -1.00000002).
    """
    est = 1.5  # [kg]
    result = simulate(
        tmp_path, "pp_hold", f"controller.load_mass_estimate={est}", "run.duration=1.0", record=True
    )
    s = result.summary
    assert s["verdict"] == "inconclusive", s
    assert s["audit_residual_rel_rms"] > s["audit_tolerance"]
    rec = read_run(result.run_dir / "run.mcap")
    qpos, qvel = rec.field("/control", "qpos"), rec.field("/control", "qvel")
    residual = rec.field("/monitor", "residual")
    model = result.setup.scene.model
    load = model.body("load").id
    missing = 1.0 - est / result.setup.scenario.model.load_mass
    data = mujoco.MjData(model)
    jac = np.zeros((3, model.nv))
    power = np.empty(len(qpos))
    for k in range(len(qpos)):
        data.qpos[:] = qpos[k]
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        mujoco.mj_jacBodyCom(model, data, jac, None, load)
        dg = missing * (-jac.T @ (model.body_mass[load] * model.opt.gravity))
        power[k] = qvel[k] @ dg
    audited = result.monitor.series().audited[: len(power)]
    r, p = residual[audited], power[audited]
    ratio = float(r @ p / (p @ p))
    misfit = float(np.sqrt(np.mean((r + p) ** 2) / np.mean(p**2)))
    assert ratio == pytest.approx(-1.0, abs=1e-3), ratio
    assert misfit < 1e-3, misfit


@pytest.mark.parametrize(
    ("c", "expected"), [(2.0, "violated"), (5.0, "diverged")], ids=["c2", "c5"]
)
def test_negative_damping_4_46(c: float, expected: str, tmp_path: Path) -> None:
    """(4.46) needs every non-controller power to be dissipative. Injected negative joint
    damping (testing.joint_power_injection = +c qd) makes dV/dt positive, and the monitor
    reports it even though the power is a known term of the balance.

    Measured on pp_hold (1 s): c = 0.5 and 1 N m s/rad are still certified (the PD damping
    wins); c = 2 is violated from 0.276 s (max dV/dt +0.16 W) without diverging; c = 5
    diverges at 0.50 s, first violation at 0.015 s.
    """
    result = simulate(tmp_path, "pp_hold", f"testing.joint_power_injection={c}", "run.duration=1.0")
    s = result.summary
    assert s["verdict"] == expected, s
    assert s["first_violation_s"] is not None and s["max_dVdt"] > 0.0
    if expected == "diverged":
        assert s["first_violation_s"] < s["diverged_at_s"]


def _min_eig_at_home(force_desired: float, kp_rot: float) -> float:
    setup = setup_run(
        load_scenario(
            "pf_hold", [f"controller.kp_rot={kp_rot}", f"controller.force_desired={force_desired}"]
        )
    )
    form = LyapunovForm(
        strategy=setup.controller.lyapunov,
        gains=setup.controller.gains,
        ks=setup.scene.params.ks,
        kr=setup.scene.params.kr,
        p_G_home=setup.home.p_G,
    )
    equilibrium = potential_hessian(
        setup.scene, form, setup.controller.references.at(0.0), (setup.data.qpos,)
    )
    assert equilibrium.found
    return float(np.linalg.eigvalsh(equilibrium.H)[0])


def test_pf_V_indefinite_4_55(tmp_path: Path) -> None:
    """(4.55) is "clearly positive" only without the force term: the corrected PF V holds
    -F*^T p_g, and under compression its Hessian gains -|F*| L against the leader's
    rotational stiffness kp_rot (THEORY section 4). With |F*| L > kp_rot, V is indefinite:
    dV/dt <= 0 still holds but certifies nothing, and the verdict must say "indefinite".

    Measured with kp_rot = 5 N m/rad, L = 0.3 m, kf = 1 (F* = F_d/2): the smallest Hessian
    eigenvalue at the equilibrium (Newton from home) is 0.430, 0.310, 0.182, 0.0467, 0.0047,
    -0.0117, -0.117, -0.476 for F_d = 0, 10, 20, 30, 33, 34, 40, 60 N: decreasing in |F*|,
    crossing zero at F* = 16.64 N, kp_rot / L = 16.67 N. The 0.3 s run at F_d = 60 N is
    "indefinite" with V_hessian_min_eig = -0.4765, while no audited step exceeds the dV/dt
    tolerance (max dV/dt +5e-8 W, numerical noise of the start from rest).
    """
    kp_rot = 5.0
    result = simulate(
        tmp_path,
        "pf_hold",
        f"controller.kp_rot={kp_rot}",
        "controller.force_desired=60.0",
        "run.duration=0.3",
    )
    s = result.summary
    assert s["verdict"] == "indefinite", s
    assert s["V_hessian_min_eig"] < 0.0
    # dV/dt <= 0 all the same: no audited step beyond tolerance, max dV/dt ~ 0 (round-off).
    assert s["first_violation_s"] is None and s["max_violation_W"] == 0.0
    assert s["max_dVdt"] <= 1e-6

    forces = [0.0, 10.0, 20.0, 30.0, 33.0, 34.0, 40.0, 60.0]  # [N] F_d, F* = F_d / 2
    eigs = [_min_eig_at_home(F, kp_rot) for F in forces]
    assert all(b < a for a, b in itertools.pairwise(eigs)), eigs
    assert eigs[0] > 0.0 and eigs[-1] < 0.0
    assert s["V_hessian_min_eig"] == pytest.approx(eigs[-1], rel=1e-3)
    i = next(j for j, e in enumerate(eigs) if e < 0.0)
    F_zero = forces[i - 1] + (forces[i] - forces[i - 1]) * eigs[i - 1] / (eigs[i - 1] - eigs[i])
    lever = result.setup.scenario.model.load_length
    assert F_zero / 2 == pytest.approx(kp_rot / lever, rel=0.01), F_zero
