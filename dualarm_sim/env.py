"""A `dm_env.Environment` over a scenario: the follower is a learned policy, the leader is not.

The scenario is built with `build.setup_run`. At every physics step the leader runs the
scenario's own leader law (the scenario controller's ``W[0]``, e.g. the PD of paper (4.12));
the **action** is the follower's commanded tool wrench ``W_2`` (6,) [N, N m], world frame,
force first. Both map to joint torques as the built-in controllers map them,
``tau = J_1^T W_1 + J_2^T W_2`` (plus ``testing.joint_power_injection``); MuJoCo adds the
gravity compensation itself (controllers/base.py). An action is held (zero-order hold) for
``control_steps`` physics steps; the leader's law is re-evaluated before each of them.

Execution: ``data.ctrl`` is written between physics steps exactly as the runner's
``SampledStepper`` writes it (split step for Euler/implicitfast, mj_fwdPosition +
mj_fwdVelocity then mj_step for RK4); no control callback is installed. So the leader is
sampled once per physics step with no delay, whatever ``controller.mode`` says: a continuous
scenario runs its leader as ``mode = "sampled"`` at ``rate_hz = 1/timestep`` would, and a
sampled scenario with a slower rate or a delay is refused (ScenarioError), because the env
would not model it.

Observation (OrderedDict of float64 arrays), at the state the step ends in:

- ``follower_position`` (3,) [m], ``follower_rotation`` (9,) R_W2 row-major: follower tool pose.
- ``follower_twist`` (6,) [m/s, rad/s]: follower tool twist, J_2 qd.
- ``sensed_wrench`` (6,) [N, N m]: F_s, the load's wrench on the follower (`measure`).
- ``desired_wrench`` (6,) [N, N m]: F_d of the active setpoint, paper sign (F_c = -F_s).
- ``leader_pose_error`` (6,) [m, rad]: p_1 - p_1d and rotation_vector(R_1 R_1d^T).
- ``time`` (1,) [s].

Reward (a default; subclass and override `DualArmEnv.reward`), at the state the step ends in:
``r = -(u . (F_d - F_c))^2 / (1 N)^2 - SPEED_WEIGHT |v_2|^2`` with F_c = -F_s, u the load axis
at home (leader tool z) and v_2 the follower's linear tool velocity; SPEED_WEIGHT = 1
[s^2/m^2], so 0.1 m/s costs as much as 0.1 N of force error.

Episode: LAST with discount 1.0 at ``run.duration`` (the last step may hold its action for
fewer physics steps so the episode ends exactly there); LAST with discount 0.0 on divergence
(non-finite state, a MuJoCo warning, |qvel| > 50 rad/s, as in runner.py), with the reason in
``divergence_reason``; that step's observation and reward may be non-finite. `reset` restores
the scenario's initial MjData exactly (mj_copyData): equal actions give bit-identical rollouts.

Example, the paper's PF follower law (4.47) as a policy::

    from dualarm_sim.env import DualArmEnv

    env = DualArmEnv("pf_hold", control_steps=5)  # policy at 200 Hz, physics at 1 kHz
    kf = env.setup.controller.gains.kf  # (6,), the scenario's force gain
    ts = env.reset()
    while not ts.last():
        obs = ts.observation
        ts = env.step(kf * (obs["desired_wrench"] + obs["sensed_wrench"]))  # W_2 = Kf (F_d - F_c)
    print(ts.observation["sensed_wrench"][:3], ts.discount, env.divergence_reason)

With ``control_steps=1`` and the scenario run as ``controller.mode = "sampled"``,
``rate_hz = 1/timestep``, this loop reproduces `runner.run` bit for bit (tests/test_env.py).
Held at 100 Hz (``control_steps=10``) the same law no longer settles: sampling matters.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Mapping, Sequence

import dm_env
import mujoco
import numpy as np
from dm_env import specs

from dualarm_sim.build import RunSetup, setup_run
from dualarm_sim.controllers.base import measure
from dualarm_sim.rotation import rotation_vector
from dualarm_sim.runner import divergence
from dualarm_sim.scenario import (
    Scenario,
    ScenarioError,
    load_scenario,
    parse_override,
    scenario_from_dict,
    scenario_to_dict,
)

__all__ = ["DualArmEnv"]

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


def _with_overrides(scenario: Scenario, overrides: Sequence[str]) -> Scenario:
    """``scenario`` with ``--set`` style overrides ("model.ks=2e4") applied and re-validated."""
    raw = scenario_to_dict(scenario)
    for text in overrides:
        path, value = parse_override(text)
        node = raw
        for part in path[:-1]:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ScenarioError(part, f"override {text!r}: {part} is not a table")
        node[path[-1]] = value
    return scenario_from_dict(scenario.name, raw)


class DualArmEnv(dm_env.Environment):
    """The scenario with the follower's tool wrench as the action; see the module docstring.

    ``scenario``: a `Scenario`, or a shipped name / .toml path for `load_scenario`.
    ``control_steps``: physics steps per env step (action held), int >= 1.
    ``overrides``: ``"table.key=value"`` strings applied to the scenario before it is built.
    Raises ScenarioError for a scenario that cannot run, ValueError for a bad control_steps.
    """

    MAX_FORCE = 200.0  # [N] action bound on each force component
    MAX_TORQUE = 20.0  # [N m] action bound on each torque component
    SPEED_WEIGHT = 1.0  # [s^2/m^2] weight of |v_2|^2 against the (force error / 1 N)^2

    def __init__(
        self, scenario: Scenario | str, *, control_steps: int = 1, overrides: Sequence[str] = ()
    ) -> None:
        if isinstance(scenario, Scenario):
            scenario = _with_overrides(scenario, overrides) if overrides else scenario
        else:
            scenario = load_scenario(scenario, overrides)
        if isinstance(control_steps, bool) or not isinstance(control_steps, int | np.integer):
            raise ValueError(f"control_steps must be an int >= 1, got {control_steps!r}")
        if control_steps < 1:
            raise ValueError(f"control_steps must be an int >= 1, got {control_steps}")
        self.control_steps = int(control_steps)
        self.setup: RunSetup = setup_run(scenario)
        stepper = self.setup.stepper
        if getattr(stepper, "sensor", None) is not None:
            raise ScenarioError(
                "controller.sensor_noise_N",
                "DualArmEnv observes the true sensor wrench; model sensor noise, filtering and "
                "delay inside your policy (set the controller.sensor_* fields to 0)",
            )
        if stepper.mode == "sampled" and (stepper.period_steps != 1 or stepper.delay_steps):
            dt = scenario.model.timestep
            raise ScenarioError(
                "controller.rate_hz",
                "DualArmEnv samples the leader law every physics step with no delay; set "
                f"controller.rate_hz = {1 / dt:g} (1/model.timestep) and controller.delay_ms = 0, "
                'or controller.mode = "continuous"',
            )
        self.scenario = scenario
        self._h = float(scenario.model.timestep)
        self._split = self.model.opt.integrator != mujoco.mjtIntegrator.mjINT_RK4
        self._initial = mujoco.MjData(self.model)
        mujoco.mj_copyData(self._initial, self.model, self.setup.data)
        self._k = 0  # physics steps taken this episode
        self._needs_reset = True
        self.divergence_reason: str | None = None
        bound = np.array([self.MAX_FORCE] * 3 + [self.MAX_TORQUE] * 3)
        self._action_spec = specs.BoundedArray(
            (6,), np.float64, -bound, bound, name="follower_wrench"
        )
        self._observation_spec = OrderedDict(
            (name, specs.Array((n,), np.float64, name=name)) for name, n in OBSERVATION_FIELDS
        )

    # ------------------------------------------------------------------- the world it wraps
    @property
    def model(self) -> mujoco.MjModel:
        return self.setup.scene.model

    @property
    def data(self) -> mujoco.MjData:
        """The live MjData the env steps (read it; writing it changes the episode)."""
        return self.setup.data

    # ---------------------------------------------------------------------------- dm_env API
    def observation_spec(self) -> OrderedDict[str, specs.Array]:
        return self._observation_spec

    def action_spec(self) -> specs.BoundedArray:
        """Follower tool wrench W_2 (6,) [N, N m], world frame, |force| <= MAX_FORCE and
        |torque| <= MAX_TORQUE per component."""
        return self._action_spec

    def reset(self) -> dm_env.TimeStep:
        """Back to the scenario's initial state, exactly; returns the FIRST time step."""
        mujoco.mj_copyData(self.data, self.model, self._initial)
        self._k = 0
        self._needs_reset = False
        self.divergence_reason = None
        self.setup.controller.set_time(0.0)
        return dm_env.restart(self._observe())

    def step(self, action: np.ndarray) -> dm_env.TimeStep:
        """Hold the follower wrench ``action`` for up to ``control_steps`` physics steps.

        On a fresh env or after a LAST step this is `reset` and ``action`` is ignored.
        Raises ValueError for an action of the wrong shape, non-finite or out of bounds.
        """
        if self._needs_reset:
            return self.reset()
        W_2 = self._validated(action)
        for _ in range(min(self.control_steps, self.setup.n_steps - self._k)):
            self._physics_step(W_2)
            self.divergence_reason = divergence(self.data)
            if self.divergence_reason is not None:
                break
        observation = self._observe()
        reward = self.reward(observation, W_2)
        if self.divergence_reason is not None:
            self._needs_reset = True
            return dm_env.termination(reward, observation)  # discount 0.0
        if self._k >= self.setup.n_steps:
            self._needs_reset = True
            return dm_env.truncation(reward, observation)  # discount 1.0
        return dm_env.transition(reward, observation)

    # -------------------------------------------------------------------- overridable parts
    def reward(self, observation: Mapping[str, np.ndarray], action: np.ndarray) -> float:
        """Default reward: -(load-axis force error / 1 N)^2 - SPEED_WEIGHT |v_2|^2.

        Force error e = u . (F_d - F_c)[:3], F_c = -F_s, u = load axis at home. Subclass to
        replace; ``observation`` is the one returned with this step, ``action`` the held W_2.
        """
        u = self.setup.home.u
        e = float(u @ (observation["desired_wrench"][:3] + observation["sensed_wrench"][:3]))
        v = observation["follower_twist"][:3]
        return -(e**2) - self.SPEED_WEIGHT * float(v @ v)

    # ------------------------------------------------------------------------------ inside
    def _validated(self, action: np.ndarray) -> np.ndarray:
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
                f"action {W_2.tolist()} is out of bounds (|force| <= {self.MAX_FORCE} N, "
                f"|torque| <= {self.MAX_TORQUE} N m per component); clip it with "
                "np.clip(action, spec.minimum, spec.maximum)"
            )
        return W_2

    def _physics_step(self, W_2: np.ndarray) -> None:
        """One physics step: leader law and W_2 -> tau, written into ctrl, then integrate.

        The same sequence as SampledStepper(period_steps=1, delay_steps=0), so a policy that
        computes the built-in follower law reproduces the built-in run bit for bit.
        """
        m, d, controller = self.model, self.data, self.setup.controller
        controller.set_time(self._k * self._h)
        if self._split:
            mujoco.mj_step1(m, d)
        else:
            mujoco.mj_fwdPosition(m, d)
            mujoco.mj_fwdVelocity(m, d)
        out = controller.evaluate(m, d)
        W = out.W.copy()
        W[1] = W_2
        tau = np.einsum("aij,ai->j", out.state.J, W)  # as Controller.evaluate maps W
        if controller.gains.joint_power_injection:
            tau += controller.gains.joint_power_injection * out.state.qvel
        controller.write(d, tau)
        if self._split:
            mujoco.mj_step2(m, d)
        else:
            mujoco.mj_step(m, d)
        self._k += 1

    def _observe(self) -> OrderedDict[str, np.ndarray]:
        m, d, scene = self.model, self.data, self.setup.scene
        mujoco.mj_fwdPosition(m, d)  # after mj_step the kinematics are the pre-step state's
        st = measure(m, d, scene)
        sp = self.setup.controller.references.setpoint_at(self._k * self._h)  # moved by a path
        leader_error = np.concatenate([st.p[0] - sp.p_1d, rotation_vector(st.R[0] @ sp.R_1d.T)])
        values = (
            st.p[1],
            st.R[1].ravel(),
            st.xdot[1],
            st.F_s,
            sp.F_d,
            leader_error,
            [d.time],
        )
        return OrderedDict(
            (name, np.array(v, dtype=np.float64))
            for (name, _), v in zip(OBSERVATION_FIELDS, values, strict=True)
        )
