"""Gymnasium: a thin wrapper over the dm_control environment of `dualarm_sim.suite`.

    import gymnasium
    import dualarm_sim.gym  # registers "dualarm_sim/DualArm-v0"

    env = gymnasium.make("dualarm_sim/DualArm-v0", scenario="pf_hold", control_steps=5)
    obs, info = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())

(``gymnasium.make("dualarm_sim.gym:dualarm_sim/DualArm-v0", ...)`` imports this module
itself.) Spaces, reward and episode are those of `suite.DualArmTask`: the action is the
follower's tool wrench W_2, a ``Box`` (6,) float64 [N, N m] within +-200 N / +-20 N m; the
observation a ``Dict`` of float64 ``Box`` es named as in `suite.OBSERVATION_FIELDS`.
``terminated`` is a divergence (dm_env discount 0; its reason in ``info["divergence_reason"]``),
``truncated`` the end of ``run.duration``. The physics is deterministic: ``seed`` seeds only
``env.np_random`` (the scenario's own randomness is its ``run.seed``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from dualarm_sim.api import Overrides
from dualarm_sim.scenario import Scenario
from dualarm_sim.suite import OBSERVATION_FIELDS, load

try:
    import gymnasium
    from gymnasium import spaces
except ImportError as err:  # the [rl] extra is not installed
    from dualarm_sim.errors import DualArmError

    raise DualArmError(
        "gymnasium", f'dualarm_sim.gym needs gymnasium ({err}); pip install "dualarm-sim[rl]"'
    ) from None

ENV_ID = "dualarm_sim/DualArm-v0"

__all__ = ["ENV_ID", "DualArmGymEnv"]


class DualArmGymEnv(gymnasium.Env[dict[str, Any], np.ndarray]):
    """``suite.load(scenario, overrides, control_steps=...)`` behind Gymnasium's API.

    ``render_mode``: None or "rgb_array" (dm_control's offscreen renderer; needs an OpenGL
    backend, e.g. ``MUJOCO_GL=egl`` on a headless machine).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 50}  # noqa: RUF012 (gymnasium's)

    def __init__(
        self,
        scenario: Scenario | str | Path = "pf_hold",
        overrides: Overrides = (),
        control_steps: int = 1,
        render_mode: str | None = None,
    ) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.render_mode = render_mode
        self.dm_env = load(scenario, overrides, control_steps=control_steps)
        spec = self.dm_env.action_spec()
        self.action_space = spaces.Box(spec.minimum, spec.maximum, (6,), np.float64)
        self.observation_space = spaces.Dict(
            {name: spaces.Box(-np.inf, np.inf, (n,), np.float64) for name, n in OBSERVATION_FIELDS}
        )

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        super().reset(seed=seed)
        ts = self.dm_env.reset()
        return dict(ts.observation), {}

    def step(
        self, action: np.ndarray
    ) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        ts = self.dm_env.step(np.asarray(action, dtype=np.float64))
        reason = self.dm_env.task.divergence_reason
        terminated = bool(ts.last() and reason is not None)
        truncated = bool(ts.last() and reason is None)
        return (
            dict(ts.observation),
            float(ts.reward),
            terminated,
            truncated,
            {"divergence_reason": reason},
        )

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array":
            return None
        frame: np.ndarray = self.dm_env.physics.render(height=240, width=320)
        return frame


if ENV_ID not in gymnasium.registry:
    gymnasium.register(id=ENV_ID, entry_point="dualarm_sim.gym:DualArmGymEnv")
