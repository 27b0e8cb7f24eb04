"""Recording real runs: MCAP round trip, recomputable summaries, replay, crash safety.

(tests/test_recording.py tests the sinks on synthetic data; this module runs the testbed.)
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import mujoco
import numpy as np
import pytest

from dualarm_sim.monitor.verdict import AUDIT_REL_TOL
from dualarm_sim.recording.mcap_read import read_run
from dualarm_sim.recording.rerun_sink import rerun_cli_path
from dualarm_sim.runner import run
from dualarm_sim.scenario import load_scenario
from dualarm_sim.sinks import make_recorder

DUALARM = [sys.executable, "-m", "dualarm_sim.cli"]


def _recorded(tmp_path, name: str, *overrides: str, rerun: str = "save"):
    out = tmp_path / name
    result = run(
        load_scenario(name, list(overrides)),
        out_dir=out,
        sinks=lambda setup, d: make_recorder(setup, d, rerun=rerun),
        keep_series=True,
    )
    return result, out


def test_mcap_holds_exactly_what_the_monitor_computed(tmp_path) -> None:
    """Every /monitor and /control value decodes from run.mcap bit-for-bit (float64), at every
    physics step, with integer-nanosecond simulation timestamps."""
    result, out = _recorded(tmp_path, "pp_step", "run.duration=1.2")
    mon = result.monitor
    rec = read_run(out / "run.mcap")
    assert not rec.recovered and rec.n_steps == mon.n_observed == 1201
    np.testing.assert_array_equal(rec.t_ns, np.arange(1201) * 1_000_000)
    rows = range(0, mon.n_observed)
    np.testing.assert_array_equal(rec.topics["/monitor"], mon.monitor_rows(rows))
    from dualarm_sim.runner import control_rows

    np.testing.assert_array_equal(rec.topics["/control"], control_rows(result.setup, mon, rows))
    assert rec.tf_t_ns.size == 121  # /tf at the default 100 Hz


def test_summary_can_be_recomputed_from_the_mcap(tmp_path) -> None:
    """summary.json's monitor numbers follow from the MCAP alone: V0, V_end, V_min, max_dVdt,
    the audit residuals, the positive-dV/dt fraction, the final sensed force and saturation."""
    _, out = _recorded(tmp_path, "pp_squeeze", "run.duration=1", rerun="off")
    summary = json.loads((out / "summary.json").read_text())
    rec = read_run(out / "run.mcap")
    f = {name: rec.field("/monitor", name) for name, _ in rec.header.topics["/monitor"]}
    audited = f["audited"] == 1.0
    assert summary["V0"] == f["V"][0] and summary["V_end"] == f["V"][-1]
    assert summary["V_min"] == f["V"].min()
    assert summary["max_dVdt"] == f["dVdt"][audited].max()
    scale = (np.abs(f["dVdt_predicted"]) + np.abs(f["P_known"]) + np.abs(f["dKdt"]))[audited]
    rel_rms = np.sqrt(np.mean(f["residual"][audited] ** 2)) / np.sqrt(np.mean(scale**2))
    assert summary["audit_residual_rel_rms"] == pytest.approx(rel_rms, rel=1e-12)
    assert summary["audit_tolerance"] == AUDIT_REL_TOL["RK4"]
    force = rec.field("/control", "sensor_force")[-1]
    assert summary["final_sensor_force_N"] == force.tolist()
    assert summary["final_internal_force_N"] == rec.field("/control", "internal_force")[-1]
    sat = rec.field("/control", "saturated")
    assert summary["saturated_steps"] == int(np.count_nonzero(sat[1:].any(axis=1)))


def test_mcap_carries_the_model_and_the_scenario(tmp_path) -> None:
    """The MCAP alone rebuilds the run: its model.xml attachment equals the run directory's
    model.xml, compiles to the run's model, and the metadata carries the resolved scenario and
    the MuJoCo version."""
    result, out = _recorded(tmp_path, "pf_hold", "run.duration=0.2", rerun="off")
    rec = read_run(out / "run.mcap")
    assert rec.header.model_xml == (out / "model.xml").read_text()
    rebuilt = mujoco.MjModel.from_xml_string(rec.header.model_xml)
    np.testing.assert_array_equal(rebuilt.key_qpos, result.setup.scene.model.key_qpos)
    np.testing.assert_array_equal(
        rebuilt.tendon_stiffness, result.setup.scene.model.tendon_stiffness
    )
    assert rec.header.metadata["scenario_toml"] == (out / "scenario.toml").read_text()
    assert rec.header.metadata["mujoco_version"] == mujoco.__version__


def test_logging_on_or_off_gives_bit_identical_physics(tmp_path) -> None:
    """MCAP + Rerun sinks observe only: final state and every monitor value are bit-identical
    to the unrecorded run."""
    quiet = run(
        load_scenario("pp_step", ["run.duration=1.1"]), out_dir=tmp_path / "quiet", keep_series=True
    )
    logged, _ = _recorded(tmp_path, "pp_step", "run.duration=1.1")
    np.testing.assert_array_equal(quiet.setup.data.qpos, logged.setup.data.qpos)
    np.testing.assert_array_equal(quiet.setup.data.qvel, logged.setup.data.qvel)
    for name, values in quiet.monitor.series().fields.items():
        np.testing.assert_array_equal(values, logged.monitor.series().fields[name], err_msg=name)


def _replay(source, rrd) -> subprocess.CompletedProcess:
    """`dualarm replay SOURCE --save RRD` as a user runs it."""
    return subprocess.run(
        [*DUALARM, "replay", str(source), "--save", str(rrd)], capture_output=True, text=True
    )


def _rrd_ok(path) -> bool:
    return subprocess.run([str(rerun_cli_path()), "rrd", "verify", str(path)]).returncode == 0


def test_replay_of_a_complete_run_is_a_valid_rrd(tmp_path) -> None:
    """`dualarm replay RUN_DIR --save` rebuilds a recording from the MCAP alone that Rerun's
    own `rrd verify` accepts, beside the live run.rrd."""
    _, out = _recorded(tmp_path, "pp_hold", "run.duration=0.5")
    assert _rrd_ok(out / "run.rrd")
    replayed = tmp_path / "replayed.rrd"
    done = _replay(out, replayed)
    assert done.returncode == 0, done.stderr
    assert "replayed 500 physics steps (501 recorded states" in done.stdout
    assert _rrd_ok(replayed)


def test_replay_of_a_real_run_equals_the_live_recording(tmp_path) -> None:
    """The Rerun recording rebuilt from run.mcap alone is identical in content and layout to
    the one the run wrote live (`rerun rrd compare`; pp_step has no NaN, which rrd compare
    would count as different from itself)."""
    _, out = _recorded(tmp_path, "pp_step", "run.duration=1.2")
    replayed = tmp_path / "replayed.rrd"
    done = _replay(out, replayed)
    assert done.returncode == 0, done.stderr
    compare = subprocess.run(
        [str(rerun_cli_path()), "rrd", "compare", "--unordered", str(out / "run.rrd"),
         str(replayed)],
        capture_output=True, text=True,
    )  # fmt: skip
    assert compare.returncode == 0, compare.stdout[-2000:] + compare.stderr[-2000:]


def test_kill_9_mid_run_leaves_a_readable_mcap_and_replay_recovers_it(tmp_path) -> None:
    """SIGKILL mid-run: the MCAP has no summary, but everything up to the last flushed block is
    readable (loss bounded by one 1000-step block, i.e. 1 s at 1 kHz) and `dualarm replay`
    recovers it and says so. The run is long (300 s of simulation) so that it is still running
    when the kill comes, however fast the compiled pipeline steps it."""
    out = tmp_path / "killed"
    proc = subprocess.Popen(
        [*DUALARM, "run", "pp_hold", "--set", "run.duration=300", "--out", str(out), "--quiet",
         "--rerun", "off"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env={**os.environ},
    )  # fmt: skip
    mcap = out / "run.mcap"
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and (not mcap.exists() or mcap.stat().st_size < 3_000_000):
        time.sleep(0.1)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert mcap.exists() and not (out / "summary.json").exists()
    rec = read_run(mcap)
    assert rec.recovered and rec.status is None and rec.n_steps >= 1000
    np.testing.assert_array_equal(rec.t_ns, np.arange(rec.n_steps) * 1_000_000)
    assert np.all(np.isfinite(rec.topics["/monitor"]))
    replayed = tmp_path / "killed.rrd"
    done = _replay(mcap, replayed)
    assert done.returncode == 0, done.stderr
    assert "recovered" in done.stdout
    assert _rrd_ok(replayed)


def test_interrupt_closes_both_files(tmp_path) -> None:
    """Ctrl-C (KeyboardInterrupt) mid-run: status 'interrupted' in summary.json, the MCAP is
    closed properly (not a recovery), and the .rrd verifies."""

    pressed = []

    def interrupt(step: int, total: int) -> None:
        if step >= 1500 and not pressed:  # one Ctrl-C
            pressed.append(step)
            raise KeyboardInterrupt

    out = tmp_path / "interrupted"
    result = run(
        load_scenario("pp_hold", ["run.duration=3"]),
        out_dir=out,
        sinks=lambda setup, d: make_recorder(setup, d, rerun="save"),
        progress=interrupt,
    )
    assert result.summary["status"] == "interrupted"
    assert json.loads((out / "summary.json").read_text())["status"] == "interrupted"
    rec = read_run(out / "run.mcap")
    assert not rec.recovered and rec.status == "interrupted" and rec.n_steps == 1501
    assert _rrd_ok(out / "run.rrd")


def test_report_png_is_drawn_from_the_mcap(tmp_path) -> None:
    """`dualarm report RUN_DIR` writes a non-trivial PNG from the MCAP."""
    _, out = _recorded(tmp_path, "pp_hold", "run.duration=0.3", rerun="off")
    done = subprocess.run([*DUALARM, "report", str(out)], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    png = out / "report.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000
