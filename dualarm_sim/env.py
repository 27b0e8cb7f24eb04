"""`DualArmEnv`: the dm_control environment of `dualarm_sim.suite`, constructed like a class.

There is one implementation, `suite.DualArmTask` on a `suite.DualArmPhysics` (observations,
reward, episode ends and execution are documented in suite.py). ``DualArmEnv(scenario,
control_steps=..., overrides=...)`` is that `dm_control.rl.control.Environment` (so also a
`dm_env.Environment`), with shortcuts ``setup``, ``scenario``, ``model``, ``data`` and
``divergence_reason``; a subclass may override `reward` as it could before::

    from dualarm_sim.env import DualArmEnv

    env = DualArmEnv("pf_hold", control_steps=5)  # == suite.load("pf_hold", control_steps=5)
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from dualarm_sim.api import Overrides
from dualarm_sim.build import RunSetup
from dualarm_sim.scenario import Scenario
from dualarm_sim.suite import (
    MAX_FORCE,
    MAX_TORQUE,
    OBSERVATION_FIELDS,
    _control_steps,
    _require_dm_control,
    make_physics_and_task,
)

_require_dm_control()

from dm_control.rl import control  # noqa: E402  (after the clear message if it is missing)

__all__ = ["OBSERVATION_FIELDS", "DualArmEnv"]


class DualArmEnv(control.Environment):
    """`suite.load(scenario, overrides, control_steps=...)` as a class; see suite.py.

    Raises ScenarioError for a scenario that cannot run, ValueError for a bad control_steps.
    """

    MAX_FORCE = MAX_FORCE  # [N] action bound on each force component
    MAX_TORQUE = MAX_TORQUE  # [N m] action bound on each torque component

    def __init__(
        self, scenario: Scenario | str | Path, *, control_steps: int = 1, overrides: Overrides = ()
    ) -> None:
        n_sub = _control_steps(control_steps)
        physics, task = make_physics_and_task(scenario, overrides)
        if type(self).reward is not DualArmEnv.reward:  # a subclass's reward is the task's
            task.reward = self.reward
        super().__init__(physics, task, n_sub_steps=n_sub, time_limit=float("inf"))
        self.control_steps = n_sub

    def reward(self, observation: Mapping[str, np.ndarray], action: np.ndarray) -> float:
        """The task's reward (`suite.DualArmTask.reward`); override in a subclass."""
        reward: float = self.task.__class__.reward(self.task, observation, action)
        return reward

    @property
    def setup(self) -> RunSetup:
        setup: RunSetup = self.task.setup
        return setup

    @property
    def scenario(self) -> Scenario:
        return self.setup.scenario

    @property
    def model(self) -> mujoco.MjModel:
        return self.physics.model.ptr

    @property
    def data(self) -> mujoco.MjData:
        """The live MjData the environment steps (read it; writing it changes the episode)."""
        return self.physics.data.ptr

    @property
    def divergence_reason(self) -> Any:
        return self.task.divergence_reason
