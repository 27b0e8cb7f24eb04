"""The operational-space model of each arm (THEORY section 2, paper (4.2) and (4.9)).

    M qdd + C qd + g = tau + J^T F                    (4.2)
    Lambda = J^-T M J^-1,  mu = J^-T (C - M J^-1 Jdot) J^-1,  p = J^-T g
    Lambda xdd + mu xdot + p = J^-T tau + F           (4.9)

Every quantity is checked against an independent route: finite differences, the other
formula, MuJoCo's own bias force, gravity compensation and equations of motion.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from dualarm_sim.controllers.laws import spring_wrench
from dualarm_sim.opspace import (
    SIGMA_MIN_SINGULAR,
    SingularityError,
    arm_jacobian,
    arm_jacobian_dot,
    gravity_torque,
    mass_matrix,
    operational_space,
)
from dualarm_sim.rotation import rotation_vector
from dualarm_sim.scene import SceneParams, build_scene

ARMS = ("leader", "follower")


def _arm(scene, name: str):
    return scene.leader if name == "leader" else scene.follower


def _state(scene, seed: int, dq: float = 0.2, qd: float = 1.0) -> mujoco.MjData:
    """Home + seeded joint offsets (std dq [rad]) and velocities (std qd [rad/s]), mj_forward.

    Seeds are fixed; every state used is checked to be well away from singular.
    """
    rng = np.random.default_rng(seed)
    data = scene.make_data()
    data.qpos[:] += rng.normal(0.0, dq, scene.model.nq)
    data.qvel[:] = rng.normal(0.0, qd, scene.model.nv)
    mujoco.mj_forward(scene.model, data)
    for arm in scene.arms:
        sigma = np.linalg.svd(arm_jacobian(scene.model, data, arm), compute_uv=False)[-1]
        assert sigma > 5 * SIGMA_MIN_SINGULAR, f"seed {seed}: {arm.name} too close to singular"
    return data


@pytest.fixture(scope="module")
def states(default_scene) -> list[mujoco.MjData]:
    return [_state(default_scene, seed) for seed in (1, 2, 3)]


def _shifted(scene, data: mujoco.MjData, dqpos: np.ndarray) -> mujoco.MjData:
    """A scratch MjData at qpos + dqpos (same qvel), position stage computed."""
    out = mujoco.MjData(scene.model)
    out.qpos[:] = data.qpos + dqpos
    out.qvel[:] = data.qvel
    mujoco.mj_fwdPosition(scene.model, out)
    return out


@pytest.mark.parametrize("name", ARMS)
def test_jacobian_matches_finite_differences(default_scene, states, name) -> None:
    """J (translational rows, rotational rows) == central FD of the tool-site pose, to 1e-6.

    Column k: (p(q + e_k eps) - p(q - e_k eps)) / 2 eps and the same for the rotation vector of
    R(q +- e_k eps) R(q)^T (world-frame angular velocity, as mj_jacSite). eps = 1e-5 rad:
    truncation eps^2/6 |x'''| ~ 1e-11, rounding 1e-16/eps ~ 1e-11 (measured 3e-11).
    """
    scene, arm = default_scene, _arm(default_scene, name)
    eps = 1e-5
    for data in states:
        J = arm_jacobian(scene.model, data, arm)
        R0 = data.site_xmat[arm.tool_site].reshape(3, 3)
        J_fd = np.empty((6, 6))
        for k, adr in enumerate(arm.qpos_adr):
            step = np.zeros(scene.model.nq)
            step[adr] = eps
            plus, minus = _shifted(scene, data, step), _shifted(scene, data, -step)
            site = arm.tool_site
            J_fd[:3, k] = (plus.site_xpos[site] - minus.site_xpos[site]) / (2 * eps)
            rv_plus = rotation_vector(plus.site_xmat[site].reshape(3, 3) @ R0.T)
            rv_minus = rotation_vector(minus.site_xmat[site].reshape(3, 3) @ R0.T)
            J_fd[3:, k] = (rv_plus - rv_minus) / (2 * eps)
        np.testing.assert_allclose(J, J_fd, rtol=0, atol=1e-6)


@pytest.mark.parametrize("name", ARMS)
def test_jacobian_dot_matches_finite_differences(default_scene, states, name) -> None:
    """Jdot (mj_jacDot) == (J(q + h qd) - J(q - h qd)) / 2h, to 1e-8 absolute (|Jdot| ~ 2).

    h = 1e-5 s with |qd| ~ 1 rad/s. The error is FD truncation: 6.8e-8 measured at h = 1e-4,
    so ~7e-10 at h = 1e-5 (h^2 scaling, measured 6.7e-10); rounding ~1e-16/h = 1e-11.
    """
    scene, arm = default_scene, _arm(default_scene, name)
    h = 1e-5
    for data in states:
        Jdot = arm_jacobian_dot(scene.model, data, arm)
        J_plus = arm_jacobian(scene.model, _shifted(scene, data, h * data.qvel), arm)
        J_minus = arm_jacobian(scene.model, _shifted(scene, data, -h * data.qvel), arm)
        assert np.abs(Jdot).max() > 0.1  # not a trivially zero comparison
        np.testing.assert_allclose(Jdot, (J_plus - J_minus) / (2 * h), rtol=0, atol=1e-8)


@pytest.mark.parametrize("name", ARMS)
def test_lambda_two_ways_and_kinetic_energy(default_scene, states, name) -> None:
    """Lambda = J^-T M J^-1 == (J M^-1 J^T)^-1 to 1e-9 relative; 1/2 xd^T Lambda xd = KE.

    Both Lambda routes are exact algebra; with cond(Lambda) ~ 200 rounding is ~1e-13
    (measured 6e-16), so 1e-9 catches any wrong block or transpose. Kinetic energy in the two
    spaces agrees to 1e-10 relative (measured 7e-16). Lambda is symmetric positive definite.
    """
    scene, arm = default_scene, _arm(default_scene, name)
    for data in states:
        osp = operational_space(scene.model, data, arm)
        Lambda_2 = np.linalg.inv(osp.J @ np.linalg.solve(osp.M, osp.J.T))
        scale = np.abs(osp.Lambda).max()
        np.testing.assert_allclose(osp.Lambda, Lambda_2, rtol=0, atol=1e-9 * scale)
        np.testing.assert_allclose(osp.Lambda, osp.Lambda.T, rtol=0, atol=1e-12 * scale)
        assert np.linalg.eigvalsh(osp.Lambda).min() > 0
        qd = data.qvel[arm.dof_adr]
        xd = osp.J @ qd
        assert 0.5 * xd @ osp.Lambda @ xd == pytest.approx(0.5 * qd @ osp.M @ qd, rel=1e-10)


def test_arm_mass_matrices_are_the_blocks_of_mujocos(default_scene, states) -> None:
    """The two trees do not couple: M's off-diagonal blocks are exactly 0, and the sum of the
    arms' 1/2 qd^T M qd equals MuJoCo's kinetic energy data.energy[1] (1e-12 relative).
    """
    scene = default_scene
    lead, foll = scene.leader.dof_adr, scene.follower.dof_adr
    for data in states:
        M = mass_matrix(scene.model, data)
        np.testing.assert_array_equal(M[np.ix_(lead, foll)], 0.0)
        kinetic = sum(
            0.5
            * data.qvel[a.dof_adr]
            @ operational_space(scene.model, data, a).M
            @ data.qvel[a.dof_adr]
            for a in scene.arms
        )
        assert kinetic == pytest.approx(data.energy[1], rel=1e-12)


@pytest.mark.parametrize("name", ARMS)
def test_christoffel_c_matches_mujoco_bias(default_scene, states, name) -> None:
    """C qd == qfrc_bias - g (MuJoCo's RNE Coriolis/centrifugal force), to 1e-7 N m.

    C comes from Christoffel symbols of M by central differences (eps = 1e-6 rad): rounding
    ~1e-16 |M| / eps ~ 3e-10 per dM entry, summed over six dofs and |qd| ~ 1 (measured
    <= 6e-10); the terms compared are 0.13-3.2 N m. Also Mdot - 2C is skew-symmetric (the
    property that makes C the Christoffel form), with Mdot by central FD in time (h = 1e-5 s):
    1e-7 relative.
    """
    scene, arm = default_scene, _arm(default_scene, name)
    h = 1e-5
    for data in states:
        osp = operational_space(scene.model, data, arm, with_coriolis=True)
        qd = data.qvel[arm.dof_adr]
        bias = data.qfrc_bias[arm.dof_adr] - osp.g
        assert np.abs(bias).max() > 0.1
        np.testing.assert_allclose(osp.C @ qd, bias, rtol=0, atol=1e-7)
        M_plus = operational_space(scene.model, _shifted(scene, data, h * data.qvel), arm).M
        M_minus = operational_space(scene.model, _shifted(scene, data, -h * data.qvel), arm).M
        N = (M_plus - M_minus) / (2 * h) - 2 * osp.C
        np.testing.assert_allclose(N + N.T, 0.0, rtol=0, atol=1e-7 * np.abs(N).max())


@pytest.mark.parametrize("name", ARMS)
def test_lambda_dot_half_minus_mu_is_skew(default_scene, states, name) -> None:
    """y^T (Lambda_dot/2 - mu) y ~ 0 for seeded random y: skew-symmetric, not zero.

    Lambda_dot by central FD in time, (Lambda(q + h qd) - Lambda(q - h qd)) / 2h, h = 1e-5 s.
    Its truncation error h^2/6 |Lambda'''| was measured as 2.6e-6 absolute at h = 1e-4, so
    ~2.6e-8 at h = 1e-5; over these states |Lambda_dot| is 5-600 and the symmetric residual
    <= 2e-9 relative of it; mu's Christoffel FD adds ~1e-10. Tolerance: 1e-7 * max|Lambda_dot|
    * |y|^2 (>= 50x margin).
    The matrix itself is far from zero (the paper's (4.40) "D_dot/2 - H = 0" is too strong):
    its skew part is 4-28 in norm (asserted > 1), so the check is about the symmetric part only.
    """
    scene, arm = default_scene, _arm(default_scene, name)
    h = 1e-5
    rng = np.random.default_rng(99)
    for data in states:
        osp = operational_space(scene.model, data, arm, with_coriolis=True)
        L_plus = operational_space(scene.model, _shifted(scene, data, h * data.qvel), arm)
        L_minus = operational_space(scene.model, _shifted(scene, data, -h * data.qvel), arm)
        Lambda_dot = (L_plus.Lambda - L_minus.Lambda) / (2 * h)
        S = Lambda_dot / 2 - osp.mu
        tol = 1e-7 * np.abs(Lambda_dot).max()
        for y in rng.normal(size=(20, 6)):
            assert abs(y @ S @ y) < tol * (y @ y)
            assert abs(y @ osp.mu @ y) > 1e3 * abs(y @ S @ y)  # not a tiny-vs-tiny comparison
        assert np.linalg.norm(S - S.T) / 2 > 1.0


@pytest.mark.parametrize("name", ARMS)
def test_operational_space_equation_holds_on_a_real_step(default_scene, name) -> None:
    """Paper (4.9): Lambda xdd + mu xdot + p = J^-T tau + F on MuJoCo's own accelerations.

    State: home, follower joints offset (spring stretched: |F_s| ~ 200 N), random qvel and
    ctrl in [-2, 2] N m; mj_forward gives qacc (what mj_step integrates). xdd = J qacc + Jdot qd.
    tau = qfrc_actuator: ctrl plus MuJoCo's gravity compensation (actuatorgravcomp), which for
    gravcomp = 1 bodies equals g, so J^-T tau - p = J^-T ctrl; this is asserted (no clamping).
    F = external wrench at the tool frame: the follower's is F_s (spring_wrench, the force the
    load exerts on it); the leader's is -F_s acting at the grasp point, transported to its tool
    point (moment -t_s + (p_g - p_1) x (-f_s)). That this F is the whole external load is
    checked first: qfrc_passive (tendon springs only) == J^T F to 1e-10 relative.
    Tolerance for (4.9): 1e-8 relative to the largest term (~190); the error is mu's
    Christoffel FD, ~1e-9 absolute (measured residual 4e-10 leader, 1.1e-9 follower).
    """
    scene = default_scene
    model, arm = scene.model, _arm(scene, name)
    rng = np.random.default_rng(2024)
    data = scene.make_data()
    data.qpos[scene.follower.qpos_adr] += rng.normal(0.0, 0.02, 6)
    data.qvel[:] = rng.normal(0.0, 0.5, model.nv)
    data.ctrl[:] = rng.uniform(-2.0, 2.0, model.nu)
    mujoco.mj_forward(model, data)
    np.testing.assert_array_equal(data.warning.number, 0)

    site = data.site_xpos
    p_g, p_1, p_2 = (
        site[scene.grasp_site],
        site[scene.leader.tool_site],
        site[scene.follower.tool_site],
    )
    R_g = data.site_xmat[scene.grasp_site].reshape(3, 3)
    R_2 = data.site_xmat[scene.follower.tool_site].reshape(3, 3)
    F_s = spring_wrench(p_g, R_g, p_2, R_2, scene.params.ks, scene.params.kr)
    assert np.linalg.norm(F_s) > 10.0
    if name == "follower":
        F = F_s
    else:
        F = np.concatenate([-F_s[:3], -F_s[3:] + np.cross(p_g - p_1, -F_s[:3])])

    osp = operational_space(model, data, arm, with_coriolis=True)
    dofs = arm.dof_adr
    passive = data.qfrc_passive[dofs]
    np.testing.assert_allclose(passive, osp.J.T @ F, rtol=0, atol=1e-10 * np.abs(passive).max())

    tau = data.qfrc_actuator[dofs]
    np.testing.assert_allclose(tau, data.ctrl[arm.ctrl_adr] + osp.g, rtol=0, atol=1e-12)

    qd, qdd = data.qvel[dofs], data.qacc[dofs]
    xd, xdd = osp.J @ qd, osp.J @ qdd + osp.Jdot @ qd
    J_inv_T = np.linalg.inv(osp.J).T
    terms = [osp.Lambda @ xdd, osp.mu @ xd, osp.p, J_inv_T @ tau, F]
    scale = max(np.abs(t).max() for t in terms)
    residual = terms[0] + terms[1] + terms[2] - terms[3] - terms[4]
    np.testing.assert_allclose(residual, 0.0, rtol=0, atol=1e-8 * scale)
    # F matters: without it the equation fails by |F| >> tolerance
    assert np.abs(residual + F).max() > 1e4 * 1e-8 * scale


# -- gravity compensation ---------------------------------------------------------------------


def _max_speed(scene, data: mujoco.MjData, duration: float) -> float:
    """max over a ctrl = 0 run of max |qvel| [rad/s]."""
    peak = 0.0
    for _ in range(round(duration / scene.model.opt.timestep)):
        mujoco.mj_step(scene.model, data)
        peak = max(peak, float(np.abs(data.qvel).max()))
    np.testing.assert_array_equal(data.warning.number, 0)
    return peak


def test_exact_gravity_compensation_holds_limp_arms_still(default_scene) -> None:
    """ctrl = 0 with gravity compensation on: joint speeds stay < 1e-9 rad/s for 2 s.

    (a) At home (spring at rest), measured 5e-13. (b) At a seeded random pose far from home
    with the spring tendons' stiffness set to 0 (so only gravity and its compensation act),
    measured 7e-15: gravcomp cancels gravity to rounding (~1e-15 relative of ~50 N m).
    Controls show the bound is sensitive: without compensation the arms reach > 0.1 rad/s
    within 0.1 s, and a 25% load-mass error in the model moves the leader > 1e-3 rad/s.
    """
    assert _max_speed(default_scene, default_scene.make_data(), 2.0) < 1e-9

    springless = build_scene(SceneParams())
    springless.model.tendon_stiffness[:] = 0.0
    data = springless.make_data()
    data.qpos[:] = np.random.default_rng(5).uniform(-np.pi, np.pi, springless.model.nq)
    assert _max_speed(springless, data, 2.0) < 1e-9

    limp = build_scene(SceneParams(gravity_compensation=False))
    assert _max_speed(limp, limp.make_data(), 0.1) > 0.1
    wrong = build_scene(SceneParams(load_mass_estimate=1.5))
    assert _max_speed(wrong, wrong.make_data(), 0.1) > 1e-3


def test_gravity_torque_equals_gravcomp(default_scene) -> None:
    """gravity_torque (RNE at zero velocity) == qfrc_gravcomp (gravcomp = 1 on every arm body
    and on the load), to 1e-12 relative of max|g| (both are the same sum of J_com^T m g;
    measured 4e-15 absolute), at seeded random poses, both arms.

    With a load-mass estimate of 1.5 kg (true 2 kg), the leader's compensation falls short by
    exactly the missing 0.5 kg at the load's centre of mass: g - qfrc_gravcomp =
    J_com,load^T (0.5 kg * 9.81 m/s^2 * z), same tolerance; the follower is unaffected.
    """
    scene = default_scene
    wrong = build_scene(SceneParams(load_mass_estimate=1.5))
    rng = np.random.default_rng(6)
    for _ in range(5):
        q = rng.uniform(-np.pi, np.pi, scene.model.nq)
        for sc, missing in ((scene, 0.0), (wrong, 0.5)):
            model, data = sc.model, mujoco.MjData(sc.model)
            data.qpos[:] = q
            mujoco.mj_forward(model, data)
            jac_com = np.empty((3, model.nv))
            mujoco.mj_jacBodyCom(model, data, jac_com, None, sc.load_body)
            shortfall = jac_com.T @ np.array([0.0, 0.0, missing * sc.params.gravity])
            for arm in sc.arms:
                g = gravity_torque(model, data, arm)
                assert np.abs(g).max() > 1.0
                np.testing.assert_allclose(
                    g - data.qfrc_gravcomp[arm.dof_adr],
                    shortfall[arm.dof_adr],
                    rtol=0,
                    atol=1e-12 * np.abs(g).max(),
                )


# -- singularity guard ------------------------------------------------------------------------


@pytest.mark.parametrize("name", ARMS)
def test_singular_wrist_raises_naming_arm_and_sigma(default_scene, name) -> None:
    """wrist_2 = 0 aligns the wrist-1 and wrist-3 axes (UR kinematics): J loses rank.

    operational_space must raise SingularityError whose message names the arm and the
    smallest singular value (as printed, 3 significant digits); sigma_min is the SVD's, to
    1e-12 (it is ~1e-16: rank-deficient up to rounding). At home it does not raise.
    """
    scene, arm = default_scene, _arm(default_scene, name)
    home = scene.make_data()
    assert operational_space(scene.model, home, arm).sigma_min > 0.1
    data = scene.make_data()
    data.qpos[arm.qpos_adr[4]] = 0.0
    mujoco.mj_fwdPosition(scene.model, data)
    sigma = np.linalg.svd(arm_jacobian(scene.model, data, arm), compute_uv=False)[-1]
    assert sigma < 1e-12
    with pytest.raises(SingularityError) as info:
        operational_space(scene.model, data, arm)
    err = info.value
    assert err.arm == name
    assert err.sigma_min == pytest.approx(sigma, abs=1e-12)
    message = str(err)
    assert name in message
    assert f"{err.sigma_min:.3g}" in message
    other = scene.follower if name == "leader" else scene.leader
    operational_space(scene.model, data, other)  # the other arm is unaffected
