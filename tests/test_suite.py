"""Tests of dualarm_sim.suite, the dm_control environment: the dm_env contract (dm_env's own
EnvironmentTestMixin), dm_control's Physics and named access on the run's exact model, specs,
determinism, exact agreement of a hand-written PF policy with the built-in PF controller,
episode ends (duration, divergence), refusals of bad actions and settings, and the
`DualArmEnv` class (the same environment) kept for existing code."""

from __future__ import annotations

import unittest

import dm_env
import numpy as np
import pytest
from dm_control.mujoco import Physics
from dm_control.rl import control
from dm_env import test_utils

from dualarm_sim import suite
from dualarm_sim.env import DualArmEnv
from dualarm_sim.runner import run
from dualarm_sim.scenario import ScenarioError, load_scenario
from dualarm_sim.suite import OBSERVATION_FIELDS, DualArmTask


def pf_policy(env: control.Environment, obs: dict) -> np.ndarray:
    """The paper's PF follower law (4.47) as a policy: W_2 = Kf (F_d - F_c), F_c = -F_s."""
    return env.task.setup.controller.gains.kf * (obs["desired_wrench"] - (-obs["sensed_wrench"]))


def rollout(env: control.Environment, actions: np.ndarray) -> list[dm_env.TimeStep]:
    steps = [env.reset()]
    for a in actions:
        steps.append(env.step(a))
    return steps


def _assert_identical(runs: list[list[dm_env.TimeStep]]) -> None:
    """Every run's time steps equal the first's: step type, reward, discount, observation."""
    for steps in runs[1:]:
        for ref, ts in zip(runs[0], steps, strict=True):
            assert (ts.step_type, ts.reward, ts.discount) == (
                ref.step_type,
                ref.reward,
                ref.discount,
            )
            for name in ref.observation:
                np.testing.assert_array_equal(ts.observation[name], ref.observation[name])


class TestDmEnvContract(test_utils.EnvironmentTestMixin, unittest.TestCase):
    """dm_env's own interface checks; the sequence runs through two LAST -> FIRST cycles."""

    def make_object_under_test(self) -> control.Environment:
        return suite.load("pf_hold", ["run.duration=0.05"], control_steps=5)

    def make_action_sequence(self):
        for _ in range(25):  # 10 steps per episode
            yield np.zeros(6)


def test_observations_match_their_specs() -> None:
    env = suite.load("pf_hold", ["run.duration=0.03"], control_steps=3)
    spec = env.observation_spec()
    assert [(k, s.shape) for k, s in spec.items()] == [(k, (n,)) for k, n in OBSERVATION_FIELDS]
    steps = rollout(env, np.zeros((12, 6)))  # 10 steps to the end, then FIRST, MID
    assert steps[10].last() and steps[11].first()
    for ts in steps:
        assert list(ts.observation) == list(spec)
        for name, value in ts.observation.items():
            spec[name].validate(value)  # shape and dtype float64
            assert np.all(np.isfinite(value)), name
        if not ts.first():
            env.reward_spec().validate(ts.reward)
            env.discount_spec().validate(ts.discount)
    a = env.action_spec()
    assert a.shape == (6,) and a.dtype == np.float64
    np.testing.assert_array_equal(a.maximum, [200.0] * 3 + [20.0] * 3)
    np.testing.assert_array_equal(a.minimum, -a.maximum)
    # Contents: at home the spring is unstretched; F_d = 10 N pushing toward the leader.
    first = env.reset().observation
    np.testing.assert_allclose(first["sensed_wrench"], 0.0, atol=1e-9)
    np.testing.assert_allclose(
        first["desired_wrench"][:3], -10.0 * env.task.setup.home.u, atol=1e-12
    )
    np.testing.assert_allclose(first["follower_position"], env.task.setup.home.p_2, atol=1e-12)
    np.testing.assert_allclose(
        first["follower_rotation"], env.task.setup.home.R_2.ravel(), atol=1e-12
    )
    np.testing.assert_allclose(first["leader_pose_error"], 0.0, atol=1e-9)
    assert env.step(np.zeros(6)).observation["time"][0] == pytest.approx(3e-3, abs=1e-15)


def test_rollouts_with_equal_actions_are_bit_identical() -> None:
    actions = np.random.default_rng(0).uniform(-5.0, 5.0, size=(40, 6))
    overrides = ["run.duration=0.2", "controller.force_steps=[{t = 0.1, force = 20.0}]"]
    kw = {"control_steps": 2, "overrides": overrides}
    env_a, env_b = suite.load("pf_force_step", **kw), suite.load("pf_force_step", **kw)
    runs = [rollout(env_a, actions), rollout(env_b, actions), rollout(env_a, actions)]  # + reset
    _assert_identical(runs)


def test_pf_policy_reproduces_builtin_pf_sampled_run_exactly(tmp_path) -> None:
    """Tolerance: none, equality. The env runs the same operations in the same order as
    SampledStepper(period 1, delay 0): same mj_step1/mj_step2 (or fwdPosition, fwdVelocity,
    mj_step under RK4), the same leader law, W_2 = kf (F_d - (-F_s)), which is kf (F_d + F_s)
    bit for bit since IEEE negation is exact, and the same einsum tau = J^T W. The extra
    mj_fwdPosition of the env's observation only recomputes derived quantities. If this ever
    fails by rounding, the env's W -> tau mapping has drifted from Controller.evaluate."""
    for integrator in ("RK4", "implicitfast"):
        scenario = load_scenario("pf_force_step", [f'model.integrator="{integrator}"'])
        rate = 1.0 / scenario.model.timestep
        builtin = load_scenario(
            "pf_force_step",
            [
                f'model.integrator="{integrator}"',
                "run.duration=2.0",  # spans the force step 10 N -> 20 N at t = 1.5 s
                'controller.strategy="pf"',
                'controller.mode="sampled"',
                f"controller.rate_hz={rate}",
                "controller.backend=python",  # bit for bit: the env runs the python law
            ],
        )
        result = run(builtin, out_dir=tmp_path / integrator)
        assert result.summary["status"] == "completed"

        env = suite.load(scenario, ["run.duration=2.0", "controller.backend=python"])
        ts = env.reset()
        while not ts.last():
            ts = env.step(pf_policy(env, ts.observation))
        assert ts.discount == 1.0
        np.testing.assert_array_equal(
            ts.observation["sensed_wrench"][:3], result.summary["final_sensor_force_N"]
        )
        np.testing.assert_array_equal(env.physics.data.qpos, result.setup.data.qpos)
        np.testing.assert_array_equal(env.physics.data.qvel, result.setup.data.qvel)


def test_episode_ends_with_last_at_the_duration() -> None:
    env = suite.load("pf_hold", ["run.duration=0.023"], control_steps=5)
    steps = rollout(env, np.zeros((5, 6)))  # 23 physics steps: 5 + 5 + 5 + 5 + 3
    assert [ts.step_type for ts in steps] == [dm_env.StepType.FIRST] + [dm_env.StepType.MID] * 4 + [
        dm_env.StepType.LAST
    ]
    assert steps[-1].discount == 1.0 and env.task.divergence_reason is None
    assert steps[-1].observation["time"][0] == pytest.approx(0.023, abs=1e-12)
    assert env.step(np.zeros(6)).first()  # auto-reset, action ignored


def test_divergence_ends_with_discount_zero() -> None:
    env = suite.load("pf_hold")
    env.reset()
    follower = env.task.setup.scene.follower
    env.physics.data.qvel[follower.dof_adr[0]] = 60.0  # [rad/s], > QVEL_RUNAWAY
    ts = env.step(np.zeros(6))
    assert ts.last() and ts.discount == 0.0
    assert "runaway" in env.task.divergence_reason
    assert env.step(np.zeros(6)).first() and env.task.divergence_reason is None


def test_default_reward_and_a_task_subclass_override() -> None:
    env = suite.load("pf_hold")
    env.reset()
    # At rest at home: F_s = 0, v_2 ~ 0, so r = -(10 N)^2.
    assert env.step(np.zeros(6)).reward == pytest.approx(-100.0, rel=1e-3)

    class Zero(DualArmTask):
        def reward(self, observation, action) -> float:
            return 0.0

    zero = suite.load("pf_hold", task_class=Zero)
    zero.reset()
    assert zero.step(np.zeros(6)).reward == 0.0


@pytest.mark.parametrize(
    ("action", "message"),
    [
        (np.zeros(5), "shape"),
        (np.zeros((1, 6)), "shape"),
        ([0.0] * 5 + [float("nan")], "finite"),
        ([float("inf")] + [0.0] * 5, "finite"),
        ([250.0] + [0.0] * 5, "out of bounds"),
        ([0.0] * 5 + [-25.0], "out of bounds"),
        ("push", "numbers"),
    ],
)
def test_bad_action_raises(action, message) -> None:
    env = suite.load("pf_hold")
    env.reset()
    with pytest.raises(ValueError, match=message):
        env.step(action)


def test_refusals_and_overrides() -> None:
    for bad in (0, 1.5, True):
        with pytest.raises(ValueError, match="control_steps"):
            suite.load("pf_hold", control_steps=bad)
    with pytest.raises(ScenarioError, match="every physics step"):
        suite.load("sampled_delay")  # 500 Hz with a 2 ms delay: not what the env runs
    env = suite.load(load_scenario("pf_hold"), {"run.duration": 0.01, "model.ks": 2e4})
    assert (env.task.setup.scenario.run.duration, env.task.setup.scenario.model.ks) == (0.01, 2e4)
    assert env.task.setup.n_steps == 10


def test_a_sensor_chain_is_refused() -> None:
    """The env observes the true wrench: a scenario with sensor noise/filter/delay is refused
    instead of silently ignoring them."""
    with pytest.raises(ScenarioError, match="sensor"):
        suite.load("realistic_sensor")


def test_physics_is_dm_controls_on_the_runs_exact_model_with_named_access() -> None:
    """The Physics wraps the very MjModel the build made (shared, not a copy), and dm_control's
    named indexing reads the state by MuJoCo names."""
    env = suite.load("pf_hold", ["run.duration=0.01"])
    physics = env.physics
    assert isinstance(physics, Physics)
    assert physics.model.ptr is env.task.setup.scene.model
    env.reset()
    home = env.task.setup.data.qpos  # the build's initial state (home keyframe)
    named = physics.named.data.qpos
    for i, arm in enumerate(("leader", "follower")):
        for j, joint in enumerate(("shoulder_pan", "shoulder_lift", "elbow")):
            assert named[f"{arm}/{joint}"] == home[6 * i + j]
    env.step(np.zeros(6))
    assert physics.data.time == pytest.approx(1e-3, abs=1e-15)
    assert physics.named.data.qvel["follower/elbow"] == physics.data.qvel[8]


def test_reset_step_and_task_seed_determinism() -> None:
    """Two environments with the same seed, and one reset twice, give bit-identical rollouts
    under the same random actions; the dm_control task seed is the task's RandomState."""
    actions = np.random.default_rng(1).uniform(-3.0, 3.0, size=(12, 6))
    a = suite.load("pp_hold", ["run.duration=0.02"], control_steps=2, random=7)
    b = suite.load("pp_hold", ["run.duration=0.02"], control_steps=2, random=7)
    assert a.task.random.randint(1 << 30) == b.task.random.randint(1 << 30)
    runs = [rollout(a, actions), rollout(b, actions), rollout(a, actions)]
    _assert_identical(runs)


def test_dualarmenv_is_the_same_environment() -> None:
    """The class kept for existing code is the suite's environment, not a second one."""
    env = DualArmEnv("pf_hold", control_steps=2, overrides=["run.duration=0.01"])
    ref = suite.load("pf_hold", ["run.duration=0.01"], control_steps=2)
    assert isinstance(env, control.Environment) and isinstance(env.task, DualArmTask)
    for x, y in zip(rollout(env, np.ones((6, 6))), rollout(ref, np.ones((6, 6))), strict=True):
        assert (x.step_type, x.reward) == (y.step_type, y.reward)
    assert env.divergence_reason is None and env.setup.n_steps == 10
    assert env.data is env.physics.data.ptr and env.model is env.task.setup.scene.model

    class Zero(DualArmEnv):
        def reward(self, observation, action) -> float:
            return 0.0

    zero = Zero("pf_hold")
    zero.reset()
    assert zero.step(np.zeros(6)).reward == 0.0


def test_without_dm_control_load_says_which_command_installs_it(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    from dualarm_sim.errors import DualArmError

    monkeypatch.setattr(suite, "_IMPORT_ERROR", ImportError("No module named 'dm_control'"))
    with pytest.raises(DualArmError, match=r'pip install "dualarm-sim\[rl\]"'):
        suite.load("pf_hold")


def test_compiled_and_python_envs_agree(tmp_path) -> None:
    """The env on the compiled backend (the law plugin as a period-1 digital controller with
    an external follower wrench) against the python one, RK4 and implicitfast, the PF policy
    at every physics step over a force step: observations to 1e-9 of their scale (the
    backends' round-off, amplified by the loop, stays ~1e-13), and it matches the built-in
    compiled sampled run like the python env matches the python one (to 1e-9 here: the policy
    computes F_s in numpy, the plugin in C)."""
    for integrator in ("RK4", "implicitfast"):
        over = [f'model.integrator="{integrator}"', "run.duration=0.3"]
        over += ["controller.force_steps=[{t = 0.1, force = 20.0}]"]
        envs = {b: DualArmEnv("pf_hold", overrides=[*over, f"controller.backend={b}"])
                for b in ("python", "compiled")}  # fmt: skip
        assert envs["compiled"].setup.backend == "compiled"
        final = {}
        for b, env in envs.items():
            ts = env.reset()
            while not ts.last():
                ts = env.step(pf_policy(env, ts.observation))
            final[b] = ts.observation
        for key, value in final["python"].items():
            scale = max(float(np.max(np.abs(value))), 1e-3)
            assert np.max(np.abs(final["compiled"][key] - value)) <= 1e-9 * scale, key
        builtin = run(
            load_scenario(
                "pf_hold",
                [*over, 'controller.mode="sampled"', "controller.backend=compiled",
                 f"controller.rate_hz={1 / envs['compiled'].setup.scenario.model.timestep}"],
            ),
            out_dir=tmp_path / integrator,
        )  # fmt: skip
        # the env held each action for 1 step (control_steps=1), as the period-1 controller
        d = np.max(np.abs(envs["compiled"].data.qpos - builtin.setup.data.qpos))
        assert d <= 1e-9


def test_compiled_and_python_envs_agree_on_a_load_path() -> None:
    """pf_transport with a path moving inside 0.3 s: the compiled env's leader law follows the
    path at each sample's time like the python env's (observations to 1e-9 of their scale, as
    above), and the path moved the follower (so the two are not resting states)."""
    path = (
        "targets.path=[{t = 0.05, offset = [0.0, 0.0, 0.0]}, {t = 0.25, offset = [0.0, 0.03,"
        " 0.03], angle = -0.1}]"
    )
    over = ["run.duration=0.3", path]
    envs = {b: DualArmEnv("pf_transport", overrides=[*over, f"controller.backend={b}"])
            for b in ("python", "compiled")}  # fmt: skip
    assert envs["compiled"].setup.backend == "compiled"
    first, final = {}, {}
    for b, env in envs.items():
        ts = env.reset()
        first[b] = ts.observation
        while not ts.last():
            ts = env.step(pf_policy(env, ts.observation))
        final[b] = ts.observation
    for key, value in final["python"].items():
        scale = max(float(np.max(np.abs(value))), 1e-3)
        assert np.max(np.abs(final["compiled"][key] - value)) <= 1e-9 * scale, key
    moved = final["compiled"]["follower_position"] - first["compiled"]["follower_position"]
    assert np.max(np.abs(moved)) > 0.01  # [m] the path lifts and carries 3 cm
