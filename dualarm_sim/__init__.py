"""dualarm-sim: a MuJoCo testbed for two industrial arms that handle one object together.

The flow a newcomer should follow is scenario -> model -> in-step law -> monitor -> sinks:
`scenario.py` (typed, validated run description), `scene.py` (the compiled MuJoCo model and
named handles), `controllers/` (laws that run inside the physics step), `monitor/` (the
Lyapunov function and the power-balance audit), `recording/` (MCAP and Rerun sinks), and
`runner.py`, the one place that steps the physics.

The public API (`api.py`): `run` (one scenario, results in memory, files only when sinks are
asked for), `load_scenario`, `Scenario`, `DualArmError` (base of every refusal) and
`ScenarioError`. Environments: `dualarm_sim.suite.load` (dm_control) and `dualarm_sim.gym`
(Gymnasium, ``gymnasium.make("dualarm_sim/DualArm-v0")``).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from dualarm_sim.errors import DualArmError
from dualarm_sim.version import __version__

if TYPE_CHECKING:
    from dualarm_sim.api import RunResult, run
    from dualarm_sim.scenario import Scenario, ScenarioError, load_scenario

# Loaded on first use (PEP 562), so `import dualarm_sim.scenario` and `dualarm list` do not
# pay for MuJoCo and the runner.
_LAZY = {
    "RunResult": "dualarm_sim.api",
    "run": "dualarm_sim.api",
    "Scenario": "dualarm_sim.scenario",
    "ScenarioError": "dualarm_sim.scenario",
    "load_scenario": "dualarm_sim.scenario",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'dualarm_sim' has no attribute {name!r}")


__all__ = [
    "DualArmError",
    "RunResult",
    "Scenario",
    "ScenarioError",
    "__version__",
    "load_scenario",
    "run",
]
