"""dualarm-sim: a MuJoCo testbed for two industrial arms that handle one object together.

The flow a newcomer should follow is scenario -> model -> in-step law -> monitor -> sinks:
`scenario.py` (typed, validated run description), `scene.py` (the compiled MuJoCo model and
named handles), `controllers/` (laws that run inside the physics step), `monitor/` (the
Lyapunov function and the power-balance audit), `recording/` (MCAP and Rerun sinks), and
`runner.py`, the one place that steps the physics.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("dualarm-sim")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0+unknown"
