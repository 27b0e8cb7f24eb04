"""A dm_control environment over a scenario: the follower is a learned policy, the leader is not.

    from dualarm_sim import suite

    env = suite.load("pf_hold", control_steps=5)  # policy at 200 Hz, physics at 1 kHz
    env.physics.named.data.qpos["follower/shoulder_pan"]  # dm_control named access
    kf = env.task.setup.controller.gains.kf  # (6,), the scenario's force gain
    ts = env.reset()
    while not ts.last():
        obs = ts.observation
        ts = env.step(kf * (obs["desired_wrench"] + obs["sensed_wrench"]))  # W_2 = Kf (F_d - F_c)

`load` returns a `dm_control.rl.control.Environment` built on a `dm_control.mujoco.Physics`
wrapping the run's exact compiled `mujoco.MjModel` (the scenario built by `build.setup_run`,
the same object `runner.run` steps) and a `dm_control.suite.base.Task`, `DualArmTask`, so
``physics.named``, ``dm_control.viewer.launch(env)`` and dm_control agents work.

At every physics step the leader runs the scenario's own leader law (the controller's ``W[0]``,
e.g. the PD of paper (4.12)); the **action** is the follower's commanded tool wrench ``W_2``
(6,) [N, N m], world frame, force first. Both map to joint torques as the built-in controllers
map them, ``tau = J_1^T W_1 + J_2^T W_2`` (plus ``testing.joint_power_injection``); MuJoCo adds
the gravity compensation itself (controllers/base.py). An action is held (zero-order hold) for
``control_steps`` physics steps; the leader's law is re-evaluated before each of them.

Execution: `FollowerStepper` (the one place that advances the environment's physics) steps
with the runner's own digital controller, a ``SampledStepper`` at one sample per physics step
and no delay (split step for Euler/implicitfast, mj_fwdPosition + mj_fwdVelocity then mj_step
for RK4), driving `PolicyFollower`, the scenario's controller with its follower row replaced by
the action; no control callback is installed. On the compiled backend (``controller.backend``,
default auto: when the library loads and the strategy has a compiled law) the same digital
controller runs inside mj_step as the law plugin in sampled mode (period 1, no delay) with the
follower wrench taken from its plugin state, written before each physics step. So the leader
is sampled once per physics step with no delay, whatever ``controller.mode`` says: a
continuous scenario runs its leader as ``mode = "sampled"`` at ``rate_hz = 1/timestep`` would,
and a sampled scenario with a slower rate or a delay is refused (ScenarioError), because the
environment would not model it.

Observation (OrderedDict of float64 arrays), at the state the step ends in:

- ``follower_position`` (3,) [m], ``follower_rotation`` (9,) R_W2 row-major: follower tool pose.
- ``follower_twist`` (6,) [m/s, rad/s]: follower tool twist, J_2 qd.
- ``sensed_wrench`` (6,) [N, N m]: F_s, the load's wrench on the follower (`measure`).
- ``desired_wrench`` (6,) [N, N m]: F_d of the active setpoint, paper sign (F_c = -F_s).
- ``leader_pose_error`` (6,) [m, rad]: p_1 - p_1d and rotation_vector(R_1 R_1d^T).
- ``time`` (1,) [s].

Reward (a default; subclass `DualArmTask` and override `DualArmTask.reward`), at the state the
step ends in: ``r = -(u . (F_d - F_c))^2 / (1 N)^2 - SPEED_WEIGHT |v_2|^2`` with F_c = -F_s, u
the load axis at home (leader tool z) and v_2 the follower's linear tool velocity;
SPEED_WEIGHT = 1 [s^2/m^2], so 0.1 m/s costs as much as 0.1 N of force error.

Episode: LAST with discount 1.0 at ``run.duration`` (the last step may hold its action for
fewer physics steps so the episode ends exactly there); LAST with discount 0.0 on divergence
(non-finite state, a MuJoCo warning, |qvel| > 50 rad/s, as in runner.py), with the reason in
``task.divergence_reason``; that step's observation and reward may be non-finite. Reset
restores the scenario's initial MjData exactly (mj_copyData): equal actions give bit-identical
rollouts. With ``control_steps=1`` and the scenario run as ``controller.mode = "sampled"``,
``rate_hz = 1/timestep``, the PF policy above reproduces `runner.run` bit for bit
(tests/test_suite.py).

dm_control is an optional dependency (``pip install "dualarm-sim[rl]"``); `load` says so when
it is missing.
"""

from __future__ import annotations

import dataclasses
import math
from collections import OrderedDict
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from dualarm_sim.api import Overrides, resolve_scenario
from dualarm_sim.build import RunSetup, initial_data, setup_run
from dualarm_sim.controllers.base import Controller
from dualarm_sim.controllers.execution import SampledStepper
from dualarm_sim.controllers.measure import ArmsState, measure
from dualarm_sim.controllers.references import Setpoint
from dualarm_sim.errors import DualArmError
from dualarm_sim.native.backend import CompiledStepper, compiled_scene, compiled_unavailable
from dualarm_sim.rotation import rotation_vector
from dualarm_sim.runner import divergence
from dualarm_sim.scenario import Scenario, ScenarioError

try:
    from dm_control import mujoco as dm_mujoco
    from dm_control.mujoco import wrapper as dm_wrapper
    from dm_control.rl import control
    from dm_control.suite import base
    from dm_env import specs
except ImportError as _missing:  # the [rl] extra is not installed
    _IMPORT_ERROR: ImportError | None = _missing
else:
    _IMPORT_ERROR = None

__all__ = [
    "OBSERVATION_FIELDS",
    "DualArmPhysics",
    "DualArmTask",
    "FollowerStepper",
    "PolicyFollower",
    "load",
]

#: (name, shape) of every observation entry, in order; units in the module docstring.
OBSERVATION_FIELDS: tuple[tuple[str, int], ...] = (
    ("follower_position", 3),
    ("follower_rotation", 9),
    ("follower_twist", 6),
    ("sensed_wrench", 6),
    ("desired_wrench", 6),
    ("leader_pose_error", 6),
    ("time", 1),
)
MAX_FORCE = 200.0  # [N] action bound on each force component
MAX_TORQUE = 20.0  # [N m] action bound on each torque component


def _require_dm_control() -> None:
    if _IMPORT_ERROR is not None:
        raise DualArmError(
            "dm_control",
            f"dualarm_sim.suite needs dm_control ({_IMPORT_ERROR}); install the RL extra: "
            'pip install "dualarm-sim[rl]"',
        )


class PolicyFollower(Controller):
    """The scenario's controller with the follower's wrench W_2 (6,) [N, N m] set from outside
    (the policy's action, `follower_wrench`); the leader keeps the scenario's law."""

    def __init__(self, inner: Controller) -> None:
        super().__init__(inner.scene, inner.gains, inner.references)
        self.inner = inner
        self.follower_wrench = np.zeros(6)

    def law(self, state: ArmsState, setpoint: Setpoint) -> np.ndarray:
        W = np.array(self.inner.law(state, setpoint), dtype=float)
        W[..., 1, :] = self.follower_wrench
        return W


class FollowerStepper:
    """One physics step of the digital controller (period 1, no delay) with the follower's
    wrench W_2 held: the runner's `SampledStepper` on the python backend, the law plugin's
    sampled mode (`CompiledStepper`, external follower wrench) on the compiled one.

    So a policy that computes the built-in follower law reproduces the built-in sampled run
    bit for bit on the python backend (the same stepper; W_2 = kf (F_d + F_s) equals the law's
    kf (F_d - (-F_s)) exactly, IEEE negation being exact), and to round-off on the compiled one.
    """

    def __init__(self, setup: RunSetup) -> None:
        self.setup = setup
        self._h = float(setup.scene.model.opt.timestep)
        self._policy = PolicyFollower(setup.controller)
        self._sampled = SampledStepper(self._policy, period_steps=1, delay_steps=0)

    def step(self, model: mujoco.MjModel, data: mujoco.MjData, W_2: np.ndarray, k: int) -> None:
        """Advance physics step k (0-based) with the follower wrench ``W_2`` (6,) [N, N m]."""
        t = k * self._h
        self.setup.controller.set_time(t)
        stepper = self.setup.stepper
        if isinstance(stepper, CompiledStepper):
            stepper.write_follower_wrench(data, W_2)
            stepper.step(model, data, k)
        else:
            self._policy.follower_wrench = W_2
            self._policy.set_time(t)
            self._sampled.step(model, data, k)


def _compiled(setup: RunSetup) -> RunSetup:
    """``setup`` on the compiled model: the law plugin as a digital controller at one sample
    per physics step with no delay, its follower wrench external."""
    ctl = setup.controller
    scene = compiled_scene(
        setup.scene,
        ctl,
        ctl.references.at(0.0),
        sampled=(1, 0),
        external_follower=True,
        p_G_home=setup.home.p_G,
    )
    controller = type(ctl)(scene, ctl.gains, ctl.references)
    return dataclasses.replace(
        setup,
        scene=scene,
        controller=controller,
        stepper=CompiledStepper(controller, scene.model, sampled=(1, 0)),
        data=initial_data(setup.scenario, scene),
        backend="compiled",
        backend_reason="environment: compiled law library loaded",
    )


def _checked_setup(scenario: Scenario) -> RunSetup:
    """`setup_run`, refusing what the environment would not model (ScenarioError), on the
    backend the scenario asks for (built on python first: its stepper carries what is
    checked here; then moved to the compiled model when that is asked for and available)."""
    requested = scenario.controller.backend
    setup = setup_run(resolve_scenario(scenario, ['controller.backend="python"']))
    stepper = setup.stepper
    if getattr(stepper, "sensor", None) is not None:
        raise ScenarioError(
            "controller.sensor_noise_N",
            "the environment observes the true sensor wrench; model sensor noise, filtering and "
            "delay inside your policy (set the controller.sensor_* fields to 0)",
        )
    if isinstance(stepper, SampledStepper) and (stepper.period_steps != 1 or stepper.delay_steps):
        dt = scenario.model.timestep
        raise ScenarioError(
            "controller.rate_hz",
            "the environment samples the leader law every physics step with no delay; set "
            f"controller.rate_hz = {1 / dt:g} (1/model.timestep) and controller.delay_ms = 0, "
            'or controller.mode = "continuous"',
        )
    if requested != "python":
        why_not = compiled_unavailable(type(setup.controller), "sampled")
        if why_not is None:
            return _compiled(setup)
        if requested == "compiled":
            raise ScenarioError(
                "controller.backend", f'controller.backend: "compiled" is unavailable: {why_not}'
            )
    return setup


if _IMPORT_ERROR is None:

    class DualArmPhysics(dm_mujoco.Physics):
        """A dm_control Physics of the run's model whose `step` is the task's physics step
        (the leader's law and the held follower wrench), not a bare mj_step."""

        _task: DualArmTask | None = None

        def step(self, nstep: int = 1) -> None:
            """Advance up to ``nstep`` physics steps under the attached task's held action
            (fewer at the episode's end or at a divergence)."""
            if self._task is None:
                raise RuntimeError("DualArmPhysics.step: no DualArmTask attached (use load())")
            self._task.advance(self, nstep)

    class DualArmTask(base.Task):
        """The follower's tool wrench as the action; see the module docstring.

        ``setup``: a built scenario (`build.setup_run`); its initial MjData is the episode's
        start. ``random``: dm_control's task seed (nothing here is random: the scenario's
        run.seed drives any randomness of the scenario itself).
        """

        SPEED_WEIGHT = 1.0  # [s^2/m^2] weight of |v_2|^2 against the (force error / 1 N)^2

        def __init__(self, setup: RunSetup, random: Any = None) -> None:
            super().__init__(random=random)
            self.setup = setup
            self._h = float(setup.scenario.model.timestep)
            self._initial = mujoco.MjData(setup.scene.model)
            mujoco.mj_copyData(self._initial, setup.scene.model, setup.data)
            self._k = 0  # physics steps taken this episode
            self._W_2 = np.zeros(6)
            self._stepper = FollowerStepper(setup)
            self.divergence_reason: str | None = None
            bound = np.array([MAX_FORCE] * 3 + [MAX_TORQUE] * 3)
            self._action_spec = specs.BoundedArray(
                (6,), np.float64, -bound, bound, name="follower_wrench"
            )
            self._observation_spec = OrderedDict(
                (name, specs.Array((n,), np.float64, name=name)) for name, n in OBSERVATION_FIELDS
            )

        # ------------------------------------------------------------ dm_control Task API
        def action_spec(self, physics: Any) -> specs.BoundedArray:
            """Follower tool wrench W_2 (6,) [N, N m], world frame, |force| <= MAX_FORCE and
            |torque| <= MAX_TORQUE per component."""
            return self._action_spec

        def observation_spec(self, physics: Any) -> OrderedDict[str, specs.Array]:
            return self._observation_spec

        def initialize_episode(self, physics: Any) -> None:
            """Back to the scenario's initial state, exactly (mj_copyData)."""
            model = physics.model.ptr
            mujoco.mj_copyData(physics.data.ptr, model, self._initial)
            self._k = 0
            self._W_2 = np.zeros(6)
            self.divergence_reason = None
            self.setup.controller.set_time(0.0)
            super().initialize_episode(physics)

        def before_step(self, action: Any, physics: Any) -> None:
            """Validate and hold the follower wrench; ValueError for a bad action."""
            self._W_2 = self._validated(action)

        def get_observation(self, physics: Any) -> OrderedDict[str, np.ndarray]:
            m, d, scene = physics.model.ptr, physics.data.ptr, self.setup.scene
            mujoco.mj_fwdPosition(m, d)  # after mj_step the kinematics are the pre-step state's
            st = measure(m, d, scene)
            sp = self.setup.controller.references.setpoint_at(self._k * self._h)  # on a path
            leader_error = np.concatenate([st.p[0] - sp.p_1d, rotation_vector(st.R[0] @ sp.R_1d.T)])
            values = (st.p[1], st.R[1].ravel(), st.xdot[1], st.F_s, sp.F_d, leader_error, [d.time])
            return OrderedDict(
                (name, np.array(v, dtype=np.float64))
                for (name, _), v in zip(OBSERVATION_FIELDS, values, strict=True)
            )

        def get_reward(self, physics: Any) -> float:
            return self.reward(self.get_observation(physics), self._W_2)

        def get_termination(self, physics: Any) -> float | None:
            """0.0 on divergence, 1.0 at run.duration, None otherwise."""
            if self.divergence_reason is not None:
                return 0.0
            return 1.0 if self._k >= self.setup.n_steps else None

        # ------------------------------------------------------------- overridable parts
        def reward(self, observation: Mapping[str, np.ndarray], action: np.ndarray) -> float:
            """Default reward: -(load-axis force error / 1 N)^2 - SPEED_WEIGHT |v_2|^2.

            Force error e = u . (F_d - F_c)[:3], F_c = -F_s, u = load axis at home. Override
            to replace; ``observation`` is the one of this step, ``action`` the held W_2.
            """
            u = self.setup.home.u
            e = float(u @ (observation["desired_wrench"][:3] + observation["sensed_wrench"][:3]))
            v = observation["follower_twist"][:3]
            return -(e**2) - self.SPEED_WEIGHT * float(v @ v)

        # ------------------------------------------------------------------------ inside
        def advance(self, physics: Any, nstep: int) -> None:
            """Up to ``nstep`` physics steps with the held W_2; stops at the episode's end and
            at a divergence (whose reason it records)."""
            m, d = physics.model.ptr, physics.data.ptr
            for _ in range(min(int(nstep), self.setup.n_steps - self._k)):
                self._stepper.step(m, d, self._W_2, self._k)
                self._k += 1
                self.divergence_reason = divergence(d)
                if self.divergence_reason is not None:
                    break

        def _validated(self, action: Any) -> np.ndarray:
            spec = self._action_spec
            try:
                W_2 = np.array(action, dtype=np.float64)
            except (TypeError, ValueError):
                raise ValueError(f"action must be {spec.shape} numbers, got {action!r}") from None
            if W_2.shape != spec.shape:
                raise ValueError(
                    f"action must have shape {spec.shape} (follower wrench: force [N], torque "
                    f"[N m]), got shape {W_2.shape}"
                )
            if not np.all(np.isfinite(W_2)):
                raise ValueError(f"action must be finite, got {W_2.tolist()}")
            if np.any(W_2 < spec.minimum) or np.any(W_2 > spec.maximum):
                raise ValueError(
                    f"action {W_2.tolist()} is out of bounds (|force| <= {MAX_FORCE} N, "
                    f"|torque| <= {MAX_TORQUE} N m per component); clip it with "
                    "np.clip(action, spec.minimum, spec.maximum)"
                )
            return W_2


def _control_steps(control_steps: Any) -> int:
    if isinstance(control_steps, bool) or not isinstance(control_steps, int | np.integer):
        raise ValueError(f"control_steps must be an int >= 1, got {control_steps!r}")
    if control_steps < 1:
        raise ValueError(f"control_steps must be an int >= 1, got {control_steps}")
    return int(control_steps)


def make_physics_and_task(
    scenario: Scenario | str | Path,
    overrides: Overrides = (),
    *,
    task_class: type | None = None,
    random: Any = None,
) -> tuple[Any, Any]:
    """The (DualArmPhysics, DualArmTask) pair `load` builds (``task_class``: a subclass of
    DualArmTask, e.g. with another reward)."""
    _require_dm_control()
    setup = _checked_setup(resolve_scenario(scenario, overrides))
    cls = DualArmTask if task_class is None else task_class
    if not (isinstance(cls, type) and issubclass(cls, DualArmTask)):
        raise ValueError(f"task_class must be a DualArmTask subclass, got {task_class!r}")
    task = cls(setup, random=random)
    # The run's exact compiled model, shared (not copied): what runner.run would step.
    physics = DualArmPhysics.from_model(dm_wrapper.MjModel(setup.scene.model))
    mujoco.mj_copyData(physics.data.ptr, setup.scene.model, setup.data)  # at the start already
    physics._task = task
    return physics, task


def load(
    scenario: Scenario | str | Path,
    overrides: Overrides = (),
    *,
    control_steps: int = 1,
    task_class: type | None = None,
    random: Any = None,
    environment_kwargs: Mapping[str, Any] | None = None,
) -> Any:
    """A `dm_control.rl.control.Environment` of the scenario (a shipped name, a .toml path or
    a `Scenario`) with ``overrides`` (``--set`` strings or a mapping) applied.

    ``control_steps``: physics steps per environment step (the action is held), int >= 1.
    ``environment_kwargs``: passed to `control.Environment` (e.g. ``flat_observation``).
    Raises ScenarioError for a scenario the environment cannot run, ValueError for a bad
    control_steps, DualArmError when dm_control is not installed.
    """
    n_sub = _control_steps(control_steps)
    physics, task = make_physics_and_task(scenario, overrides, task_class=task_class, random=random)
    kwargs = dict(environment_kwargs or {})
    # The task ends the episode itself (exactly at run.duration): no step-count time limit.
    kwargs.setdefault("time_limit", math.inf)
    return control.Environment(physics, task, n_sub_steps=n_sub, **kwargs)
