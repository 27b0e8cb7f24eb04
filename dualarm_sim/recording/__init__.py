"""Recording: block buffer (`Recorder`), MCAP sink (the source of truth), Rerun sink (the look),
replay of an MCAP into Rerun, and a static report.

Flow: the runner declares a `RunHeader`, appends one float64 row per topic per step to a
`Recorder`, which hands `Block`s to the sinks. `read_run` decodes the MCAP (also a killed run's).
"""

from typing import TYPE_CHECKING, Any

from .header import Block, RunHeader, TopicLayout
from .recorder import Recorder, Sink

if TYPE_CHECKING:
    from .mcap_read import RecordedRun, read_run
    from .mcap_sink import McapSink
    from .replay import ReplayResult, replay_to_rerun
    from .report import make_report
    from .rerun_blueprint import build_blueprint
    from .rerun_sink import RerunSink

# The sinks, the reader and the report import foxglove, rerun and matplotlib (~1 s together):
# each loads on first use, so importing one module of the package does not import them all.
_LAZY = {
    "RecordedRun": "mcap_read",
    "read_run": "mcap_read",
    "McapSink": "mcap_sink",
    "ReplayResult": "replay",
    "replay_to_rerun": "replay",
    "make_report": "report",
    "build_blueprint": "rerun_blueprint",
    "RerunSink": "rerun_sink",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "Block",
    "McapSink",
    "RecordedRun",
    "Recorder",
    "ReplayResult",
    "RerunSink",
    "RunHeader",
    "Sink",
    "TopicLayout",
    "build_blueprint",
    "make_report",
    "read_run",
    "replay_to_rerun",
]
