"""The runner's block stepping in C (native/step_block.py) against its per-step Python loop:
the same run, bit for bit, in the summary, the monitor and every MCAP payload; and the C
divergence test against `runner.divergence`."""

from __future__ import annotations

import json
from pathlib import Path

import mujoco
import numpy as np
import pytest
from test_compiled_monitor import _messages  # every MCAP message by topic, raw bytes

from dualarm_sim.build import setup_run
from dualarm_sim.monitor.in_step import BUFFER_ROWS
from dualarm_sim.native import step_block
from dualarm_sim.native.monitor_mjcf import SensorLayout
from dualarm_sim.native.step_block import BlockStepper
from dualarm_sim.runner import QVEL_RUNAWAY, divergence, run
from dualarm_sim.scenario import load_scenario
from dualarm_sim.sinks import make_recorder

COMPILED = "controller.backend=compiled"


def _pair(tmp_path: Path, name: str, *overrides: str, **kw):
    s = load_scenario(name, [COMPILED, *overrides])
    sinks = lambda setup, d: make_recorder(setup, d, rerun="off", mcap=True)  # noqa: E731
    a = run(s, out_dir=tmp_path / "blocks", step_blocks=True, sinks=sinks, **kw)
    b = run(s, out_dir=tmp_path / "steps", step_blocks=False, sinks=sinks, **kw)
    return a, b


def _assert_same(a, b) -> None:
    """No tolerance: both loops call the same mj_step on the same data in the same order and
    hand the monitor and the recorder the same rows at the same points."""
    ma, mb = a.monitor, b.monitor
    assert ma.n_observed == mb.n_observed
    for name in mb.fields:
        np.testing.assert_array_equal(ma.fields[name], mb.fields[name], err_msg=name)
    np.testing.assert_array_equal(ma.seen, mb.seen)
    drop = {"wall_time_s"}
    assert json.dumps({k: v for k, v in a.summary.items() if k not in drop}) == json.dumps(
        {k: v for k, v in b.summary.items() if k not in drop}
    )
    assert _messages(a.run_dir / "run.mcap") == _messages(b.run_dir / "run.mcap")


@pytest.mark.parametrize(
    ("name", "duration"),
    [
        ("pp_step", "1.05"),  # a setpoint step: a block ends where the segment changes
        ("sampled_delay", "0.15"),  # the held samples come out of the plugin state per step
        ("pp_transport", "0.6"),  # the plugin follows the load path
    ],
)
def test_blocks_equal_the_per_step_loop(tmp_path: Path, name: str, duration: str) -> None:
    a, b = _pair(tmp_path, name, f"run.duration={duration}")
    assert a.setup.backend == "compiled" and a.summary["steps"] > BUFFER_ROWS
    _assert_same(a, b)


def test_blocks_equal_the_per_step_loop_on_implicitfast(tmp_path: Path) -> None:
    a, b = _pair(tmp_path, "pp_step", "run.duration=1.05", 'model.integrator="implicitfast"')
    _assert_same(a, b)


def test_divergence_stops_the_block_at_the_same_step(tmp_path: Path) -> None:
    """An unstable run (power injected) diverges mid-block: the same last step, reason and
    observed states as the per-step loop."""
    a, b = _pair(tmp_path, "pp_hold", "run.duration=1.0", "testing.joint_power_injection=50")
    assert a.summary["status"] == "diverged"
    assert a.summary["steps"] % BUFFER_ROWS != 0  # it stopped inside a block
    _assert_same(a, b)


def test_interrupt_lands_on_the_same_step(tmp_path: Path) -> None:
    class Interrupt:
        def __init__(self) -> None:
            self.pressed = False

        def __call__(self, step: int, total: int) -> None:
            if step >= 300 and not self.pressed:
                self.pressed = True
                raise KeyboardInterrupt

    s = load_scenario("pp_hold", [COMPILED, "run.duration=1.0"])
    sinks = lambda setup, d: make_recorder(setup, d, rerun="off", mcap=True)  # noqa: E731
    a = run(s, out_dir=tmp_path / "a", step_blocks=True, sinks=sinks, progress=Interrupt())
    b = run(s, out_dir=tmp_path / "b", step_blocks=False, sinks=sinks, progress=Interrupt())
    assert a.summary["status"] == "interrupted" and a.summary["steps"] == 300
    _assert_same(a, b)


def _stepper(model: mujoco.MjModel) -> BlockStepper:
    layout = SensorLayout.of(model)
    assert layout is not None
    rows = slice(layout.adr, layout.adr + layout.dim)
    return BlockStepper(model, rows, None, capacity=8, qvel_runaway=QVEL_RUNAWAY)


@pytest.mark.parametrize(
    ("spoil", "why"),
    [
        (lambda m, d: d.qvel.__setitem__(3, QVEL_RUNAWAY * 4), 3),  # above the runaway speed
        (lambda m, d: d.qvel.__setitem__(5, np.nan), 2),  # NaN: MuJoCo warns and resets
        (lambda m, d: d.qpos.__setitem__(0, np.inf), 2),
    ],
)
def test_c_divergence_test_agrees_with_runner_divergence(
    spoil, why: int, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The C loop stops after the first step whose state runner.divergence calls diverged,
    and only then."""
    monkeypatch.chdir(tmp_path)  # MuJoCo's warning writes MUJOCO_LOG.TXT to the cwd
    setup = setup_run(load_scenario("pp_hold", [COMPILED]))
    m, d = setup.scene.model, setup.data
    stepper = _stepper(m)
    result = stepper.step(m, d, 3)
    assert (result.steps, result.why) == (3, 0) and divergence(d) is None
    spoil(m, d)
    result = stepper.step(m, d, 8)
    assert result.steps == 1 and divergence(d) is not None
    # a NaN qvel makes MuJoCo's own check warn (and reset) first: either test names it
    assert result.why == why or (result.why == 1 and d.warning.number.any())
    if result.why == 1:
        assert str(divergence(d)).startswith("MuJoCo warning: mjWARN_")


def test_block_rows_are_the_sensor_rows_of_each_step() -> None:
    setup = setup_run(load_scenario("pp_step", [COMPILED]))
    m, d = setup.scene.model, setup.data
    twin = mujoco.MjData(m)
    state = np.zeros(mujoco.mj_stateSize(m, mujoco.mjtState.mjSTATE_FULLPHYSICS))
    mujoco.mj_getState(m, d, state, mujoco.mjtState.mjSTATE_FULLPHYSICS)
    mujoco.mj_setState(m, twin, state, mujoco.mjtState.mjSTATE_FULLPHYSICS)
    layout = SensorLayout.of(m)
    assert layout is not None
    result = _stepper(m).step(m, d, 5)
    for i in range(5):
        mujoco.mj_step(m, twin)
        np.testing.assert_array_equal(
            result.rows[i], twin.sensordata[layout.adr : layout.adr + layout.dim]
        )
        np.testing.assert_array_equal(result.qpos[i], twin.qpos)
    np.testing.assert_array_equal(d.qvel, twin.qvel)


def test_a_block_outside_its_capacity_is_refused() -> None:
    setup = setup_run(load_scenario("pp_hold", [COMPILED]))
    with pytest.raises(ValueError, match=r"1 \.\. 8"):
        _stepper(setup.scene.model).step(setup.scene.model, setup.data, 9)
    assert step_block.available()


def test_a_real_ctrl_c_inside_a_block_ends_the_run_at_that_block(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """SIGINT arriving while a C block steps (where a run spends nearly all of its time) is
    acted on at the block's end, after its states are taken: the run equals one interrupted
    there by the per-step loop, not one whose last recorded state is a later physical state."""
    import os
    import signal

    calls = []
    original = BlockStepper.step

    def step_then_ctrl_c(self, model, data, n):
        result = original(self, model, data, n)
        calls.append(n)
        if len(calls) == 3:  # as if the user pressed Ctrl-C during this block's C call
            os.kill(os.getpid(), signal.SIGINT)
        return result

    monkeypatch.setattr(BlockStepper, "step", step_then_ctrl_c)
    s = load_scenario("pp_transport", [COMPILED, "run.duration=3.0"])
    sinks = lambda setup, d: make_recorder(setup, d, rerun="off", mcap=True)  # noqa: E731
    a = run(s, out_dir=tmp_path / "a", step_blocks=True, sinks=sinks)
    stop = sum(calls[:3])
    assert len(calls) == 3 and a.summary["status"] == "interrupted"
    assert a.summary["steps"] == stop == 1500 < a.setup.n_steps

    class Interrupt:
        """One Ctrl-C at step `stop` (progress is called again at the end of the run)."""

        def __init__(self) -> None:
            self.pressed = False

        def __call__(self, step: int, total: int) -> None:
            if step == stop and not self.pressed:
                self.pressed = True
                raise KeyboardInterrupt

    b = run(s, out_dir=tmp_path / "b", step_blocks=False, sinks=sinks, progress=Interrupt())
    _assert_same(a, b)
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # restored
