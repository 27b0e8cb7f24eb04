"""Scenario -> model, references and controller: everything a run needs before it steps.

Checks that need the compiled model (an unreachable target pose, a singular start, an unknown
controller, an impossible execution mode) are made here and raised as ScenarioError naming the
scenario field, before anything runs.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import mujoco
import numpy as np

from dualarm_sim.controllers import UnknownControllerError, controller_class
from dualarm_sim.controllers.base import Controller, Gains
from dualarm_sim.controllers.execution import (
    ContinuousStepper,
    SampledStepper,
    control_callback,
)
from dualarm_sim.controllers.measure import frames
from dualarm_sim.controllers.references import LoadPath, References, Setpoint
from dualarm_sim.controllers.sensing import SensorParams, SensorPipeline
from dualarm_sim.kinematics import site_jacobian, solve_site_pose
from dualarm_sim.native.backend import BackendError, CompiledStepper, choose_backend, compiled_scene
from dualarm_sim.opspace import SIGMA_MIN_SINGULAR
from dualarm_sim.scenario import Scenario, ScenarioError, TargetsConfig
from dualarm_sim.scene import ArmHandles, Scene, SceneError, SceneParams, build_scene

PATH_SAMPLES = 4  # interior points per path segment checked for reach and singularity


@dataclass(frozen=True)
class HomeFrames:
    """Tool frames at the home keyframe: positions [m] (3,), rotations (3, 3), and the unit
    load axis u (leader tool z, pointing from the leader to the follower), (3,)."""

    p_1: np.ndarray
    R_1: np.ndarray
    p_2: np.ndarray
    R_2: np.ndarray
    p_G: np.ndarray
    u: np.ndarray


@dataclass
class RunSetup:
    """A scenario made concrete: scene, controller, stepper, initial data, and the backend
    that runs the law ("compiled" | "python") with the reason it was chosen (one line)."""

    scenario: Scenario
    scene: Scene
    home: HomeFrames
    controller: Controller
    stepper: ContinuousStepper | SampledStepper | CompiledStepper
    data: mujoco.MjData
    n_steps: int
    backend: str = "python"
    backend_reason: str = ""


def scene_params(scenario: Scenario) -> SceneParams:
    """The scene parameters a scenario asks for."""
    m = scenario.model
    return SceneParams(
        ks=m.ks,
        kr=m.kr,
        load_mass=m.load_mass,
        load_length=m.load_length,
        load_radius=m.load_radius,
        base_distance=m.base_distance,
        integrator=m.integrator,
        timestep=m.timestep,
        armature=m.armature,
        joint_damping=m.joint_damping,
        gravity=m.gravity,
        load_mass_estimate=scenario.controller.load_mass_estimate,
        torque_limit_scale=m.torque_limit_scale,
        leader_arm=m.leader_arm,
        follower_arm=m.follower_arm,
        joint_frictionloss=m.joint_frictionloss,
    )


def sensor_params(scenario: Scenario) -> SensorParams | None:
    """The sensor chain a sampled scenario asks for (controllers/sensing.py); None in
    continuous mode. `SensorParams.active` is False when it is the identity."""
    c = scenario.controller
    if c.mode != "sampled":
        return None
    return SensorParams(
        period_s=1.0 / c.rate_hz,
        noise_N=c.sensor_noise_N,
        noise_Nm=c.sensor_noise_Nm,
        filter_hz=c.sensor_filter_hz,
        delay_samples=round(c.sensor_delay_ms * 1e-3 * c.rate_hz),
        seed=scenario.run.seed,
    )


def home_frames(scene: Scene) -> HomeFrames:
    f = frames(scene.make_data(), scene)
    return HomeFrames(
        p_1=f.p[0], R_1=f.R[0], p_2=f.p[1], R_2=f.R[1], p_G=f.p_G, u=f.R[0][:, 2].copy()
    )


def gains(scenario: Scenario) -> Gains:
    c = scenario.controller
    kf = np.asarray(c.kf, dtype=float)
    # Torque components of the follower's wrench use the mean force gain (= kf when scalar):
    # THEORY section 4, the certificate needs one isotropic kf for all six components.
    kf6 = np.concatenate([kf, np.full(3, kf.mean())])
    return Gains(
        kp=np.asarray(c.kp, dtype=float),
        kv=np.asarray(c.kv, dtype=float),
        kp_rot=float(c.kp_rot),
        kv_rot=float(c.kv_rot),
        kf=kf6,
        follower_kv=float(c.follower_kv),
        follower_kv_rot=float(c.follower_kv_rot),
        joint_power_injection=float(scenario.testing.joint_power_injection),
    )


def references(scenario: Scenario, scene: Scene, home: HomeFrames) -> References:
    """Piecewise-constant setpoints: object offsets from targets.steps, F_d from the schedule.

    Follower target = its home pose moved by -squeeze along the load axis (toward the leader),
    so a positive squeeze compresses the load. F_d (paper sign, F_c = -F_s) points along -u:
    the follower pushes toward the leader; `force_from_targets` uses the paper's (4.47)
    F_d = ks (x_2d - x_1d - L), i.e. ks * squeeze.
    """
    c, t = scenario.controller, scenario.targets
    force0 = scene.params.ks * t.squeeze if c.force_from_targets else c.force_desired
    times = sorted({0.0, *(s.t for s in t.steps), *(f.t for f in c.force_steps)})
    setpoints = []
    for time in times:
        offset = np.zeros(3)
        for step in t.steps:
            if step.t <= time:
                offset = np.asarray(step.offset, dtype=float)
        force = force0
        for fs in c.force_steps:
            if fs.t <= time:
                force = fs.force
        F_d = np.concatenate([-force * home.u, np.zeros(3)])
        setpoints.append(
            Setpoint(
                p_1d=home.p_1 + offset,
                R_1d=home.R_1,
                p_2d=home.p_2 + offset - t.squeeze * home.u,
                R_2d=home.R_2,
                F_d=F_d,
            )
        )
    return References(times=tuple(times), setpoints=tuple(setpoints), path=load_path(t, home))


def load_path(targets: TargetsConfig, home: HomeFrames) -> LoadPath | None:
    """The load frame's path from targets.path (THEORY section 7), None without waypoints.

    The load frame's origin is the midpoint of the two tool frames at home (the bar's centre),
    its orientation the world's; the path starts there at rest at t = 0.
    """
    if not targets.path:
        return None
    axis = np.asarray(targets.path_axis, dtype=float)
    return LoadPath(
        times=np.array([0.0, *(w.t for w in targets.path)]),
        offsets=np.array([np.zeros(3), *(np.asarray(w.offset) for w in targets.path)]),
        angles=np.array([0.0, *(w.angle for w in targets.path)]),
        axis=axis / np.linalg.norm(axis),
        centre=0.5 * (home.p_1 + home.p_2),
    )


def _sigma_min(model: mujoco.MjModel, data: mujoco.MjData, arm: ArmHandles) -> float:
    J = site_jacobian(model, data, arm.tool_site)[:, arm.dof_adr]
    return float(np.linalg.svd(J, compute_uv=False)[-1])


def _check_targets_reachable(scenario: Scenario, scene: Scene, refs: References) -> None:
    """Every segment's targets, and the moved targets at every path waypoint (where the path
    is at rest), are reachable and not singular."""
    model = scene.model
    checks = [
        (time, sp, "targets.squeeze" if time == 0.0 else "targets.steps")
        for i, (time, sp) in enumerate(zip(refs.times, refs.setpoints, strict=True))
        if i > 0 or scenario.targets.squeeze  # else the home pose itself
    ]
    if refs.path is not None:
        # The path's waypoints and PATH_SAMPLES points inside each of its segments: a path can
        # pass near a singularity between two regular waypoints.
        times = refs.path.times
        for t0, t1 in itertools.pairwise(times):
            for time in np.linspace(t0, t1, PATH_SAMPLES + 2)[1:]:
                checks.append((float(time), refs.setpoint_at(float(time)), "targets.path"))
    for time, sp, field in checks:
        for arm, p_d, R_d in ((scene.leader, sp.p_1d, sp.R_1d), (scene.follower, sp.p_2d, sp.R_2d)):
            data = scene.make_data()
            ok = solve_site_pose(model, data, arm.tool_site, arm.qpos_adr, arm.dof_adr, p_d, R_d)
            sigma = _sigma_min(model, data, arm) if ok else 0.0
            if not ok or sigma < SIGMA_MIN_SINGULAR:
                why = "cannot be reached" if not ok else f"is singular (sigma_min {sigma:.3g})"
                raise ScenarioError(
                    field,
                    f"{field}: the {arm.name} target at t = {time:g} s, "
                    f"p = {np.round(p_d, 3).tolist()} m, {why}",
                )


def initial_data(scenario: Scenario, scene: Scene) -> mujoco.MjData:
    """MjData at home plus the scenario's joint offsets and velocities; refuses a singular start."""
    data = scene.make_data()
    ini = scenario.initial
    for arm, dq, qd in (
        (scene.leader, ini.leader_qpos_offset, ini.leader_qvel),
        (scene.follower, ini.follower_qpos_offset, ini.follower_qvel),
    ):
        data.qpos[arm.qpos_adr] += np.asarray(dq)
        data.qvel[arm.dof_adr] = np.asarray(qd)
    mujoco.mj_fwdPosition(scene.model, data)
    for arm in scene.arms:
        sigma = _sigma_min(scene.model, data, arm)
        if sigma < SIGMA_MIN_SINGULAR:
            raise ScenarioError(
                f"initial.{arm.name}_qpos_offset",
                f"initial.{arm.name}_qpos_offset: the start is singular for the {arm.name} "
                f"(smallest singular value of J {sigma:.3g} < {SIGMA_MIN_SINGULAR})",
            )
    return data


def setup_run(scenario: Scenario) -> RunSetup:
    """Build everything a run needs; raises ScenarioError for anything the run could not do."""
    try:
        # MuJoCo's control callback is process-global and compiling a model with a Python
        # callback installed fails ("Python exception raised"): build with none installed.
        with control_callback(None):
            scene = build_scene(scene_params(scenario))
    except SceneError as err:
        raise ScenarioError(err.field, str(err)) from None
    home = home_frames(scene)
    refs = references(scenario, scene, home)
    _check_targets_reachable(scenario, scene, refs)
    try:
        cls = controller_class(scenario.controller.strategy)
    except UnknownControllerError as err:
        raise ScenarioError("controller.strategy", str(err)) from None
    c, dt = scenario.controller, scenario.model.timestep
    # (period_steps, delay_steps) of a digital controller; None in continuous mode
    digital = (
        None
        if c.mode == "continuous"
        else (round(1.0 / (c.rate_hz * dt)), round(c.delay_ms * 1e-3 / dt))
    )
    sp = sensor_params(scenario)
    try:
        choice = choose_backend(c.backend, cls, c.mode)
        if choice.backend == "compiled":
            scene = compiled_scene(
                scene,
                cls(scene, gains(scenario), refs),
                refs.at(0.0),
                sampled=digital,
                sensor=sp,
                p_G_home=home.p_G,
            )
    except (BackendError, ValueError) as err:
        raise ScenarioError("controller.backend", str(err)) from None
    controller = cls(scene, gains(scenario), refs)
    if c.mode == "continuous":
        if c.delay_ms > 0:
            raise ScenarioError(
                "controller.delay_ms",
                'controller.delay_ms: a delay needs controller.mode = "sampled" '
                "(the continuous law runs inside the step)",
            )
        stepper: ContinuousStepper | SampledStepper | CompiledStepper = (
            CompiledStepper(controller, scene.model)
            if choice.backend == "compiled"
            else ContinuousStepper(controller)
        )
    elif choice.backend == "compiled":
        stepper = CompiledStepper(controller, scene.model, sampled=digital, sensor=sp)
    else:
        assert digital is not None
        period, delay = digital
        # An identity chain is left out, so default scenarios run exactly as without one.
        sensor = SensorPipeline(sp) if sp is not None and sp.active else None
        stepper = SampledStepper(controller, period_steps=period, delay_steps=delay, sensor=sensor)
    data = initial_data(scenario, scene)
    n_steps = round(scenario.run.duration / dt)
    return RunSetup(
        scenario, scene, home, controller, stepper, data, n_steps, choice.backend, choice.reason
    )
