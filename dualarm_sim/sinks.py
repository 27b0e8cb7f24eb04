"""Which sinks a run writes to: run.mcap (the source of truth), run.rrd or a live Rerun viewer.

The recorder gets one header per run: the resolved scenario and versions as metadata, the
exact compiled model (MJCF and binary), the per-step topic layout (/monitor, /control) and the
bodies whose poses go to /tf, so the MCAP alone is enough to replay the run and rebuild the
model.
"""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np

from dualarm_sim.build import RunSetup
from dualarm_sim.monitor.energy_monitor import MONITOR_FIELDS
from dualarm_sim.recording.header import RunHeader
from dualarm_sim.recording.mcap_sink import McapSink
from dualarm_sim.recording.recorder import Recorder
from dualarm_sim.recording.report_data import ReportData
from dualarm_sim.recording.rerun_sink import RerunSink
from dualarm_sim.runner import CONTROL_FIELDS, versions
from dualarm_sim.scenario import scenario_to_toml

RERUN_MODES = ("save", "spawn", "off")


def model_binary(model: mujoco.MjModel) -> bytes:
    """The compiled model as MuJoCo binary (.mjb) bytes."""
    buffer = np.zeros(mujoco.mj_sizeModel(model), dtype=np.uint8)
    mujoco.mj_saveModel(model, None, buffer)
    return buffer.tobytes()


def run_header(setup: RunSetup) -> RunHeader:
    """The recording header of a run (see docs/ARCHITECTURE.md)."""
    model = setup.scene.model
    bodies = tuple(model.body(i).name for i in range(1, model.nbody))
    return RunHeader(
        run_name=setup.scenario.name,
        metadata={
            "scenario_toml": scenario_to_toml(setup.scenario),
            "scenario": setup.scenario.name,
            "strategy": setup.scenario.controller.strategy,
            "sensor_sign": "sensor_force/sensor_torque = F_s: wrench the load exerts on the "
            "follower, world frame; the paper's F_c = -F_s",
            **versions(),
        },
        model_xml=setup.scene.xml,
        model_mjb=model_binary(model),
        topics={"/monitor": MONITOR_FIELDS, "/control": CONTROL_FIELDS},
        body_names=bodies,
    )


def make_recorder(
    setup: RunSetup,
    run_dir: Path,
    *,
    rerun: str | None = None,
    mcap: bool | None = None,
    report: ReportData | None = None,
) -> Recorder | None:
    """A recorder writing to the run directory; None when every sink is off.

    ``rerun`` / ``mcap`` default to the scenario's [record] table. ``report``, when given and
    the MCAP is on, is fed the same blocks (bounded data for report.png, `dualarm run`).
    """
    record = setup.scenario.record
    rerun = record.rerun if rerun is None else rerun
    mcap = record.mcap if mcap is None else mcap
    sinks: list = []
    if mcap:
        sinks.append(McapSink(run_dir / "run.mcap", threaded=True))  # encoded off the loop
        if report is not None:
            sinks.append(report)
    if rerun == "save":
        sinks.append(RerunSink(mode="save", path=run_dir / "run.rrd"))
    elif rerun == "spawn":
        # a live viewer is watched while the run steps: it gets 1-s chunks (at 1 kHz), not
        # the 5-s ones that cost less CPU per step
        sinks.append(RerunSink(mode="spawn", chunk_steps=1000))
    if not sinks:
        return None
    return Recorder(
        run_header(setup),
        sinks,
        tf_rate_hz=record.tf_rate_hz,
        timestep=setup.scenario.model.timestep,
    )
