"""The dual-arm scene (THEORY section 1): variants compile and run, home, spring sensor, energy.

Sign convention checked here and used by the package (laws.spring_wrench):
``F_s = spring_wrench(...)`` is the wrench the load exerts on the follower, ``F_s = Ks d`` with
``d = p_g - p_2`` (THEORY section 1). MuJoCo's native force/torque sensor on the massless sensor
body reports the force its parent (the follower flange) exerts on it, in the sensor site frame;
the body being massless and in equilibrium, that is minus the spring's pull. So

    R_site @ sensordata[force]  == -F_s[:3]     R_site @ sensordata[torque] == -F_s[3:]

(torque about the sensor site, which is the follower's tool point).
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from dualarm_sim.controllers.laws import spring_wrench
from dualarm_sim.kinematics import solve_site_pose
from dualarm_sim.opspace import arm_jacobian
from dualarm_sim.rotation import rotation_vector
from dualarm_sim.scene import SceneError, SceneParams, build_scene

# Relative tolerance of the spring checks. The tendons are exact (MUJOCO_NOTES): the only error
# is rounding (~1e-15) plus the IK residual that places the follower (< 1e-12 m or rad by
# solve_site_pose's tol) over displacements >= 5e-3 m / angles >= 0.05 rad, i.e. <= 2e-10.
SPRING_RTOL = 1e-9

VARIANTS = {
    "default-RK4": SceneParams(),
    "Euler": SceneParams(integrator="Euler"),
    "implicitfast": SceneParams(integrator="implicitfast"),
    "soft-sensor": SceneParams(ks=1e3, kr=5.0),
    "stiff-sensor-RK4": SceneParams(ks=1e5, kr=500.0),
    "stiff-sensor-Euler": SceneParams(ks=1e5, integrator="Euler"),
    "no-rot-spring": SceneParams(kr=0.0),
    "light-load": SceneParams(load_mass=0.5),
    "heavy-load": SceneParams(load_mass=5.0),
    "short-load": SceneParams(load_length=0.2),
    "long-load": SceneParams(load_length=0.35),
    "bases-1.1m": SceneParams(base_distance=1.1),
    "bases-1.4m": SceneParams(base_distance=1.4),
    "bases-1.8m": SceneParams(base_distance=1.8),
    "zero-gravity": SceneParams(gravity=0.0),
    "no-gravcomp": SceneParams(gravity_compensation=False),
    "wrong-load-estimate": SceneParams(load_mass_estimate=1.5),
    "damped-RK4": SceneParams(joint_damping=2.0),
    "damped-implicitfast": SceneParams(joint_damping=2.0, integrator="implicitfast"),
    "dt-2ms": SceneParams(timestep=0.002),
}


def _frames(scene, data):
    """(p_g, R_g, p_2, R_2): grasp frame and follower tool frame, world."""
    g, t = scene.grasp_site, scene.follower.tool_site
    return (
        data.site_xpos[g].copy(),
        data.site_xmat[g].reshape(3, 3).copy(),
        data.site_xpos[t].copy(),
        data.site_xmat[t].reshape(3, 3).copy(),
    )


def _sensor_world(scene, data) -> np.ndarray:
    """Native force/torque reading (needs mj_forward), rotated from the site frame to world."""
    R = data.site_xmat[scene.sensor_site].reshape(3, 3)
    f = data.sensordata[scene.force_sensor_adr : scene.force_sensor_adr + 3]
    t = data.sensordata[scene.torque_sensor_adr : scene.torque_sensor_adr + 3]
    return np.concatenate([R @ f, R @ t])


def _gravity_potential(model, data) -> float:
    """Sum over bodies of -m_b g . x_com,b [J]: the part of data.energy[0] that is not spring."""
    return float(-np.sum(model.body_mass * (data.xipos @ model.opt.gravity)))


def _axis_angle(axis: np.ndarray, theta: float) -> np.ndarray:
    quat, R = np.empty(4), np.empty(9)
    mujoco.mju_axisAngle2Quat(quat, axis, theta)
    mujoco.mju_quat2Mat(R, quat)
    return R.reshape(3, 3)


def _place_follower(scene, p_2: np.ndarray, R_2: np.ndarray) -> mujoco.MjData:
    """Data at home with the follower's joints moved (IK) so its tool frame is (p_2, R_2)."""
    data = scene.make_data()
    f = scene.follower
    assert solve_site_pose(scene.model, data, f.tool_site, f.qpos_adr, f.dof_adr, p_2, R_2)
    mujoco.mj_forward(scene.model, data)
    return data


# -- variants ---------------------------------------------------------------------------------


@pytest.mark.parametrize("params", VARIANTS.values(), ids=VARIANTS.keys())
def test_variant_compiles_homes_and_runs_warning_free(params: SceneParams) -> None:
    """Every variant compiles, its home has zero spring stretch, and 1 s of ctrl = 0 is clean.

    Home: follower tool frame == grasp frame to 1e-9 m / 1e-9 (the IK solves to 1e-12), every
    spring tendon has length < 1e-9 m, and both arms are well away from singular
    (sigma_min(J) > 0.1; the default home has 0.139). Run: from home with a seeded 0.1 rad/s
    joint-velocity disturbance (so the spring, the load and the integrator are exercised, not a
    system at rest), 1 s with every ctrl zero: data.warning.number stays all zero (MuJoCo
    silently resets the state on a bad acceleration and only counts a warning) and the state
    is finite.
    """
    scene = build_scene(params)
    model = scene.model
    data = scene.make_data()
    p_g, R_g, p_2, R_2 = _frames(scene, data)
    np.testing.assert_allclose(p_2, p_g, rtol=0, atol=1e-9)
    np.testing.assert_allclose(R_2, R_g, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(data.site_xpos[scene.sensor_site], p_2)
    assert np.all(data.ten_length[scene.spring_tendons] < 1e-9)
    for arm in scene.arms:
        sigma = np.linalg.svd(arm_jacobian(model, data, arm), compute_uv=False)[-1]
        print(f"{arm.name}: sigma_min(J) at home = {sigma:.4f}")
        assert sigma > 0.1, f"{arm.name} home is near singular: sigma_min = {sigma:.4f}"

    data.qvel[:] = np.random.default_rng(7).normal(0.0, 0.1, model.nv)
    assert np.all(data.ctrl == 0.0)
    for _ in range(round(1.0 / model.opt.timestep)):
        mujoco.mj_step(model, data)
    assert data.time == pytest.approx(1.0)
    np.testing.assert_array_equal(data.warning.number, 0)
    assert np.isfinite(data.qpos).all() and np.isfinite(data.qvel).all()


def test_unreachable_home_names_base_distance() -> None:
    """Bases too far apart (leader flange out of reach) or too close both raise SceneError."""
    for distance in (3.0, 0.5):
        with pytest.raises(SceneError) as info:
            build_scene(SceneParams(base_distance=distance))
        assert info.value.field == "model.base_distance"
        assert "model.base_distance" in str(info.value)
        assert f"base_distance {distance} m" in str(info.value)


MODEL_ARRAYS = (
    "qpos0", "key_qpos", "body_pos", "body_quat", "body_ipos", "body_iquat", "body_mass",
    "body_inertia", "body_gravcomp", "site_pos", "site_quat", "tendon_stiffness",
    "tendon_lengthspring", "geom_size", "geom_pos", "dof_armature", "dof_damping",
    "jnt_actfrcrange", "actuator_gear", "dof_frictionloss",
)  # fmt: skip


@pytest.mark.parametrize(
    "params",
    [
        SceneParams(),
        SceneParams(
            ks=1.234567891e6, kr=2345.678912, load_length=0.2345678912, load_mass=1.987654321,
            base_distance=1.123456789, timestep=0.00025, load_mass_estimate=1.2345678,
        ),
        SceneParams(
            leader_arm="ur10e", joint_frictionloss=0.123456789, joint_damping=0.123456789,
            armature=0.123456789,
        ),
    ],
    ids=["default", "many-digit parameters", "ur10e leader, friction"],
)  # fmt: skip
def test_scene_xml_compiles_to_the_same_model_bit_for_bit(params) -> None:
    """Scene.xml (the runner's model.xml) compiles again to exactly the model that runs.

    MuJoCo's MJCF writer keeps 6 significant digits; scene.py rewrites every computed value
    (home keyframe, spring stiffnesses and site offsets, load inertia, gravity-compensation
    ratio, frame offsets) at full precision, and compiles the run's model from that text.
    Equality is exact (no tolerance): any lost digit would show here.
    """
    scene = build_scene(params)
    model = scene.model
    again = mujoco.MjModel.from_xml_string(scene.xml)
    for size in ("nq", "nv", "nu", "nbody", "njnt", "nsite", "ntendon", "nsensor", "nkey"):
        assert getattr(again, size) == getattr(model, size), size
    for name in MODEL_ARRAYS:
        np.testing.assert_array_equal(getattr(again, name), getattr(model, name), err_msg=name)
    # and the scenario's joint values arrive unrounded (the MJCF writer keeps 6 digits)
    for attr, name in (
        ("dof_armature", "armature"), ("dof_damping", "joint_damping"),
        ("dof_frictionloss", "joint_frictionloss"),
    ):  # fmt: skip
        value = getattr(params, name)
        if value is not None:
            np.testing.assert_array_equal(getattr(model, attr), value, err_msg=attr)
    assert (again.opt.timestep, *again.opt.gravity) == (model.opt.timestep, *model.opt.gravity)


# -- spring force sensor ----------------------------------------------------------------------


def test_sensor_reads_ks_dp_for_a_pure_displacement(default_scene) -> None:
    """Follower displaced by dp from the grasp frame (same orientation): native force == ks dp.

    With p_2 = p_g + dp, F_s = ks (p_g - p_2) = -ks dp and the native reading is -F_s = ks dp.
    Torque must vanish (the offset tendons' moments cancel): |t| < kr * 1e-12 (IK residual).
    MuJoCo's potential energy minus the gravity potential == 1/2 ks |dp|^2. All to SPRING_RTOL.
    """
    scene, ks = default_scene, default_scene.params.ks
    model = scene.model
    rng = np.random.default_rng(11)
    home = scene.make_data()
    p_g, R_g, _, _ = _frames(scene, home)
    for magnitude in (0.005, 0.03):
        dp = rng.normal(size=3)
        dp *= magnitude / np.linalg.norm(dp)
        data = _place_follower(scene, p_g + dp, R_g)
        reading = _sensor_world(scene, data)
        np.testing.assert_allclose(reading[:3], ks * dp, rtol=0, atol=SPRING_RTOL * ks * magnitude)
        assert np.all(np.abs(reading[3:]) < scene.params.kr * 1e-12)
        U = data.energy[0] - _gravity_potential(model, data)
        assert U == pytest.approx(0.5 * ks * magnitude**2, rel=SPRING_RTOL)


def test_sensor_reads_kr_sin_theta_axis_for_a_pure_rotation(default_scene) -> None:
    """Follower rotated by theta about a world axis (R_2 = Rot(axis, theta) R_g, p_2 = p_g).

    R_g R_2^T = Rot(axis, -theta), so F_s torque = -kr sin(theta) axis and the native torque
    reads +kr sin(theta) axis; force < ks * 1e-12 (IK residual). Energy == kr (1 - cos theta),
    exactly for any angle (checked up to 3 rad, where the small-angle form is 2x off).
    All to SPRING_RTOL.
    """
    scene, kr = default_scene, default_scene.params.kr
    model = scene.model
    rng = np.random.default_rng(12)
    home = scene.make_data()
    p_g, R_g, _, _ = _frames(scene, home)
    for theta in (0.05, 0.5, 1.0, 2.0, 3.0):
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        data = _place_follower(scene, p_g, _axis_angle(axis, theta) @ R_g)
        reading = _sensor_world(scene, data)
        expected = kr * np.sin(theta) * axis
        np.testing.assert_allclose(
            reading[3:], expected, rtol=0, atol=SPRING_RTOL * kr * np.sin(theta)
        )
        assert np.all(np.abs(reading[:3]) < scene.params.ks * 1e-12)
        U = data.energy[0] - _gravity_potential(model, data)
        assert U == pytest.approx(kr * (1.0 - np.cos(theta)), rel=SPRING_RTOL)


def test_sensor_equals_minus_spring_wrench_for_general_stretch(zero_g_scene) -> None:
    """Random follower joint offsets (stretch and twist together): native == -spring_wrench.

    Compares the native reading with the package's F_s computed from the poses, so the sign
    convention (module docstring) holds for coupled force and torque. With gravity 0,
    data.energy[0] is the spring alone: == 1/2 ks |d|^2 + kr (1 - cos theta). All to SPRING_RTOL
    relative to the wrench norm / the energy (no IK here: only rounding).
    """
    scene = zero_g_scene
    ks, kr = scene.params.ks, scene.params.kr
    rng = np.random.default_rng(13)
    for _ in range(10):
        data = scene.make_data()
        data.qpos[scene.follower.qpos_adr] += rng.normal(0.0, 0.05, 6)
        mujoco.mj_forward(scene.model, data)
        p_g, R_g, p_2, R_2 = _frames(scene, data)
        F_s = spring_wrench(p_g, R_g, p_2, R_2, ks, kr)
        reading = _sensor_world(scene, data)
        np.testing.assert_allclose(
            reading[:3], -F_s[:3], rtol=0, atol=SPRING_RTOL * np.linalg.norm(F_s[:3])
        )
        np.testing.assert_allclose(
            reading[3:], -F_s[3:], rtol=0, atol=SPRING_RTOL * np.linalg.norm(F_s[3:])
        )
        theta = np.linalg.norm(rotation_vector(R_g @ R_2.T))
        U = 0.5 * ks * np.sum((p_g - p_2) ** 2) + kr * (1.0 - np.cos(theta))
        assert data.energy[0] == pytest.approx(U, rel=SPRING_RTOL)


# -- energy conservation ----------------------------------------------------------------------


def _energy_drift(integrator: str, timestep: float, duration: float = 2.0) -> float:
    """max_t |E(t) - E(0)| / E(0) for the free, undamped, zero-gravity scene, ctrl = 0.

    E = data.energy.sum() (kinetic + spring). Start: home with a seeded 0.5 rad/s joint
    velocity disturbance (peak spring stretch ~1 mm). E is sampled by mj_forward before each
    step: after an RK4 mj_step, data.energy (like xpos) is left from the last RK4 stage, a
    state that is neither the pre-step nor the post-step one (measured 2.6e-6 relative off the
    pre-step energy at 1 ms), so reading it there would add a spurious O(h) error.
    """
    scene = build_scene(SceneParams(integrator=integrator, timestep=timestep, gravity=0.0))
    assert scene.params.ks == 1e4 and scene.params.joint_damping == 0.0
    model = scene.model
    data = scene.make_data()
    data.qvel[:] = np.random.default_rng(1).normal(0.0, 0.5, model.nv)
    energy = np.empty(round(duration / timestep))
    for i in range(energy.size):
        mujoco.mj_forward(model, data)  # no control callback is installed in this process
        energy[i] = data.energy.sum()
        mujoco.mj_step(model, data)
    np.testing.assert_array_equal(data.warning.number, 0)
    assert energy[0] > 0.1  # the disturbance carries a few tenths of a joule
    return float(np.max(np.abs(energy - energy[0])) / energy[0])


def test_energy_conserved_under_rk4() -> None:
    """RK4 at 1 ms keeps total energy within 1e-4 relative over 2 s (measured 2.4e-6).

    And the residual is RK4's own truncation error, not a modelling term that does not depend
    on dt: for an oscillatory mode RK4's step has |R(i w h)|^2 = 1 - (w h)^6 / 72 + ..., an
    energy error ~h^6 per step and ~h^5 over a fixed time. So halving dt divides the drift by
    ~2^5 = 32 (measured 31.9, 32.1, 32.3 for h = 2 -> 1 -> 0.5 -> 0.25 ms); asserted in
    [24, 40], which excludes both 4th order (16) and a dt-independent floor (1).
    """
    drift_1ms = _energy_drift("RK4", 1e-3)
    drift_half = _energy_drift("RK4", 5e-4)
    print(f"RK4 energy drift: {drift_1ms:.3g} (1 ms), {drift_half:.3g} (0.5 ms)")
    assert drift_1ms < 1e-4
    assert 24.0 <= drift_1ms / drift_half <= 40.0


def test_energy_drift_under_euler_is_first_order() -> None:
    """Euler drifts far more than RK4, and halving dt roughly halves the drift.

    MuJoCo's Euler is semi-implicit (velocity first, then position with the new velocity):
    first order, so its energy error is O(h) and the ratio of the drifts at h and h/2 is ~2
    (measured 2.08, 2.03, 2.02 for h = 2 -> 1 -> 0.5 -> 0.25 ms; [1.6, 2.5] allows the O(h^2)
    remainder). Measured 8.6e-3 at 1 ms, ~3600x RK4's; asserted > 1e-3, i.e. > 10x RK4's
    bound of 1e-4.
    """
    drift_1ms = _energy_drift("Euler", 1e-3)
    drift_half = _energy_drift("Euler", 5e-4)
    print(f"Euler energy drift: {drift_1ms:.3g} (1 ms), {drift_half:.3g} (0.5 ms)")
    assert drift_1ms > 1e-3
    assert 1.6 <= drift_1ms / drift_half <= 2.5
