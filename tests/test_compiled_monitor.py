"""The compiled monitor path (monitor sensor plugin + monitor/in_step.py) against the Python
reference monitor: the stage the sensor is evaluated at, and identical results on every
shipped scenario, in the MCAP, and at divergence and interruption."""

from __future__ import annotations

import json
from pathlib import Path

import mujoco
import numpy as np
import pytest
from mcap.reader import make_reader

from dualarm_sim.build import setup_run
from dualarm_sim.monitor.in_step import final_row
from dualarm_sim.native.monitor_mjcf import SensorLayout
from dualarm_sim.runner import run
from dualarm_sim.scenario import load_scenario
from dualarm_sim.sinks import make_recorder

COMPILED = "controller.backend=compiled"
# Long enough to hold each scenario's setpoint or force step, short enough to stay lean.
SHIPPED = {
    "pp_hold": "0.2",
    "pp_step": "1.05",
    "pp_squeeze": "0.2",
    "pf_hold": "0.2",
    "pf_force_step": "1.55",
    "pf_stiff_sensor": "0.1",
    "realistic_sensor": "0.1",
    "sampled_delay": "0.1",
}


def _pair(tmp_path: Path, name: str, *overrides: str, **kw):
    s = load_scenario(name, [COMPILED, *overrides])
    a = run(s, out_dir=tmp_path / "compiled", compiled_monitor=True, **kw)
    b = run(s, out_dir=tmp_path / "python", compiled_monitor=False, **kw)
    return a, b


def _assert_same(a, b) -> None:
    """Bit-identical: the sensor copies the numbers the scratch path computes with the same
    MuJoCo functions, and the block arithmetic is shared, so no tolerance is needed (the
    issue's 1e-10 is implied)."""
    ma, mb = a.monitor, b.monitor
    assert ma.n_observed == mb.n_observed
    for name in mb.fields:
        np.testing.assert_array_equal(ma.fields[name], mb.fields[name], err_msg=name)
    np.testing.assert_array_equal(ma.audited, mb.audited)
    np.testing.assert_array_equal(ma.tau, mb.tau)
    # compared as JSON text: NaN fields (a diverged run's) then compare equal
    drop = {"wall_time_s"}
    assert json.dumps({k: v for k, v in a.summary.items() if k not in drop}) == json.dumps(
        {k: v for k, v in b.summary.items() if k not in drop}
    )


@pytest.mark.parametrize("integrator", ["RK4", "implicitfast"])
def test_sensor_row_after_a_step_is_the_pre_step_state(integrator: str) -> None:
    """After mj_step the monitor sensor holds the state the step started from (RK4's later
    stages do not overwrite it), bit-identical to a scratch evaluation of that state, and
    not the post-step state's row."""
    setup = setup_run(load_scenario("pp_step", [COMPILED, f'model.integrator="{integrator}"']))
    m, d = setup.scene.model, setup.data
    layout = SensorLayout.of(m)
    assert layout is not None
    scratch = mujoco.MjData(m)
    d.qvel[:] = 0.05 * np.sin(np.arange(m.nv))  # moving, so pre- and post-step rows differ
    for _ in range(3):
        before = final_row(m, scratch, d, layout)
        mujoco.mj_step(m, d)
        row = d.sensordata[layout.adr : layout.adr + layout.dim]
        np.testing.assert_array_equal(row, before)
        assert not np.array_equal(row, final_row(m, scratch, d, layout))


@pytest.mark.parametrize("name", sorted(SHIPPED))
def test_compiled_monitor_equals_python_monitor(tmp_path: Path, name: str) -> None:
    a, b = _pair(tmp_path, name, f"run.duration={SHIPPED[name]}")
    _assert_same(a, b)


def test_compiled_monitor_on_implicitfast(tmp_path: Path) -> None:
    a, b = _pair(tmp_path, "pp_step", "run.duration=1.05", 'model.integrator="implicitfast"')
    _assert_same(a, b)


def _messages(path: Path) -> dict[str, list[tuple[int, bytes]]]:
    """Every message of the MCAP, by topic: (log time [ns], raw payload bytes)."""
    out: dict[str, list[tuple[int, bytes]]] = {}
    with open(path, "rb") as f:
        for _, channel, message in make_reader(f).iter_messages():
            out.setdefault(channel.topic, []).append((message.log_time, bytes(message.data)))
    return out


def test_mcap_payloads_are_byte_identical(tmp_path: Path) -> None:
    """/monitor (and /control, /tf, /scene) payloads: the same bytes on both paths."""
    a, b = _pair(
        tmp_path,
        "sampled_delay",
        "run.duration=0.1",
        sinks=lambda setup, d: make_recorder(setup, d, rerun="off", mcap=True),
    )
    ma, mb = _messages(a.run_dir / "run.mcap"), _messages(b.run_dir / "run.mcap")
    assert len(ma["/monitor"]) == a.monitor.n_observed and len(ma["/tf"]) > 1
    assert ma == mb


def test_divergence_and_interrupt_observe_the_same_states(tmp_path: Path) -> None:
    power = "testing.joint_power_injection=50"
    a, b = _pair(tmp_path / "div", "pp_hold", "run.duration=1.0", power)
    assert a.summary["status"] == "diverged"
    _assert_same(a, b)

    class Interrupt:
        """One Ctrl-C at step 200 (progress is called again at the end of the run)."""

        def __init__(self) -> None:
            self.pressed = False

        def __call__(self, step: int, total: int) -> None:
            if step >= 200 and not self.pressed:
                self.pressed = True
                raise KeyboardInterrupt

    s = load_scenario("pp_hold", [COMPILED, "run.duration=1.0"])
    a = run(s, out_dir=tmp_path / "ia", compiled_monitor=True, progress=Interrupt())
    b = run(s, out_dir=tmp_path / "ib", compiled_monitor=False, progress=Interrupt())
    assert a.summary["status"] == "interrupted" and a.monitor.n_observed == 201
    _assert_same(a, b)
