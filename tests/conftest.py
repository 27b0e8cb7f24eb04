"""Shared fixtures. build_scene takes ~10-20 ms; tests share one compiled scene per session.

Tests must not mutate these models; a test that changes model fields builds its own scene.
"""

from __future__ import annotations

import mujoco
import pytest

from dualarm_sim.scene import Scene, SceneParams, build_scene


@pytest.fixture(scope="session")
def default_scene() -> Scene:
    """SceneParams() defaults: RK4 at 1 ms, gravity 9.81 with exact compensation, ks = 1e4."""
    return build_scene(SceneParams())


@pytest.fixture(scope="session")
def zero_g_scene() -> Scene:
    """As default_scene, but gravity 0: data.energy[0] is then the spring energy alone."""
    return build_scene(SceneParams(gravity=0.0))


@pytest.fixture(autouse=True)
def _no_stray_callback():
    """MuJoCo's control callback is process-global: every test starts and ends with none."""
    mujoco.set_mjcb_control(None)
    yield
    leaked = mujoco.get_mjcb_control()
    mujoco.set_mjcb_control(None)
    assert leaked is None, f"a control callback leaked out of the test: {leaked!r}"
