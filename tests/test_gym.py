"""The Gymnasium wrapper: registered id, Gymnasium's own env checker, episode ends."""

from __future__ import annotations

import os
import subprocess
import sys

import gymnasium
import numpy as np

import dualarm_sim.gym  # noqa: F401  (registers the id)
from dualarm_sim.suite import OBSERVATION_FIELDS

SHORT = ["run.duration=0.01"]

CHECK = """
import gymnasium, dualarm_sim.gym
from gymnasium.utils.env_checker import check_env
env = gymnasium.make("dualarm_sim/DualArm-v0", scenario="pf_hold", overrides=["run.duration=0.05"])
check_env(env.unwrapped)  # also renders once per render mode (rgb_array)
print("check_env passed")
"""


def test_gymnasium_env_checker_passes() -> None:
    """In a fresh process with dm_control's headless EGL renderer (the backend is chosen at
    dm_control's import, so it cannot be switched inside this test session)."""
    env = {**os.environ, "MUJOCO_GL": "egl", "PYTHONWARNINGS": "ignore"}
    done = subprocess.run(
        [sys.executable, "-c", CHECK], env=env, capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 0 and "check_env passed" in done.stdout, done.stderr[-3000:]


def test_make_spaces_and_truncation_at_the_duration() -> None:
    env = gymnasium.make("dualarm_sim/DualArm-v0", scenario="pf_hold", overrides=SHORT)
    assert env.action_space.shape == (6,) and env.action_space.dtype == np.float64
    np.testing.assert_array_equal(env.action_space.high, [200.0] * 3 + [20.0] * 3)
    assert set(env.observation_space.spaces) == {name for name, _ in OBSERVATION_FIELDS}
    obs, info = env.reset(seed=3)
    assert env.observation_space.contains(obs) and info == {}
    ends = [env.step(np.zeros(6))[2:4] for _ in range(10)]  # 10 physics steps of 1 ms
    assert ends == [(False, False)] * 9 + [(False, True)]  # truncated at run.duration


def test_divergence_terminates_with_its_reason() -> None:
    env = gymnasium.make("dualarm_sim/DualArm-v0", scenario="pf_hold", overrides=SHORT)
    env.reset(seed=0)
    inner = env.unwrapped.dm_env
    inner.physics.data.qvel[inner.task.setup.scene.follower.dof_adr[0]] = 60.0  # > 50 rad/s
    _, _, terminated, truncated, info = env.step(np.zeros(6))
    assert (terminated, truncated) == (True, False) and "runaway" in info["divergence_reason"]


def test_equal_seeds_and_actions_give_equal_rollouts() -> None:
    actions = np.random.default_rng(2).uniform(-2.0, 2.0, size=(8, 6))
    rollouts = []
    for _ in range(2):
        env = gymnasium.make("dualarm_sim/DualArm-v0", scenario="pp_hold", overrides=SHORT)
        obs, _ = env.reset(seed=5)
        steps = [obs] + [env.step(a)[0] for a in actions]
        rollouts.append(np.concatenate([np.concatenate(list(o.values())) for o in steps]))
    np.testing.assert_array_equal(rollouts[0], rollouts[1])  # bit-identical: deterministic
