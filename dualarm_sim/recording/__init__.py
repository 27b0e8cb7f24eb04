"""Recording: block buffer (`Recorder`), MCAP sink (the source of truth), Rerun sink (the look),
replay of an MCAP into Rerun, and a static report.

Flow: the runner declares a `RunHeader`, appends one float64 row per topic per step to a
`Recorder`, which hands `Block`s to the sinks. `read_run` decodes the MCAP (also a killed run's).
"""

from .header import Block, RunHeader, TopicLayout
from .mcap_read import RecordedRun, read_run
from .mcap_sink import McapSink
from .recorder import Recorder, Sink
from .replay import ReplayResult, replay_to_rerun
from .report import make_report
from .rerun_blueprint import build_blueprint
from .rerun_sink import RerunSink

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
