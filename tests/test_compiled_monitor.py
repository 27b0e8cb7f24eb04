"""The compiled monitor path (monitor sensor plugin + monitor/in_step.py) against the Python
reference monitor: the stage the sensor is evaluated at, the same V, dV/dt, residual, power
terms and verdict on every shipped scenario and on the runs that exercise each booked term,
in the MCAP, and at divergence and interruption."""

from __future__ import annotations

import json
from pathlib import Path

import mujoco
import numpy as np
import pytest
from mcap.reader import make_reader

from dualarm_sim.build import setup_run
from dualarm_sim.monitor.energy_monitor import MONITOR_FIELDS
from dualarm_sim.monitor.in_step import final_row
from dualarm_sim.native.backend import compile_model
from dualarm_sim.native.monitor_mjcf import SensorLayout, with_monitor_sensor
from dualarm_sim.recording.mcap_read import read_run
from dualarm_sim.runner import run
from dualarm_sim.scenario import load_scenario
from dualarm_sim.sinks import make_recorder

COMPILED = "controller.backend=compiled"
BOTH_MOVE = "initial.follower_qvel=[-0.3, 0.3, -0.3, 0.2, 0.0, 0.0]"
# Every shipped scenario, long enough to hold its setpoint or force step (the transports: to
# be moving along the path, which starts at 1 s), short enough to stay lean.
SHIPPED = {
    "pp_hold": "0.2",
    "pp_step": "1.05",
    "pp_squeeze": "0.2",
    "pp_hetero_squeeze": "0.1",
    "pp_transport": "1.1",
    "pf_hold": "0.2",
    "pf_force_step": "1.55",
    "pf_stiff_sensor": "0.1",
    "pf_transport": "1.1",
    "realistic_sensor": "0.1",  # sampled, noisy sensor
    "sampled_delay": "0.1",
}
SATURATE = (
    "model.torque_limit_scale=0.3",
    "initial.leader_qvel=[2.0, -2.0, 2.0, 0.0, 0.0, 0.0]",
    "initial.follower_qvel=[-2.0, 2.0, -2.0, 0.0, 0.0, 0.0]",
)
SAMPLED = ("controller.mode=sampled", "controller.rate_hz=500", "model.timestep=0.00025")
# Every booked term in both strategies (tests/test_power_terms.py's runs, shorter): the
# follower damping (PF only) and the joint damping are exercised by no shipped scenario.
TERMS = {
    "P_joint_damping": ("model.joint_damping=2", BOTH_MOVE),
    "P_follower_damping": ("controller.follower_kv=30", "controller.follower_kv_rot=1", BOTH_MOVE),
    "P_injected": ("testing.joint_power_injection=1", BOTH_MOVE),
    "P_saturation": SATURATE,
    "P_sampling": (*SAMPLED, BOTH_MOVE),
}
TERM_CASES = [
    (term, name)
    for term in TERMS
    for name in ("pp_hold", "pf_hold")
    if not (term == "P_follower_damping" and name == "pp_hold")  # a PF option
]

# The C audit (monitor_plugin.c, lyapunov.c) evaluates the reference's formulas on the same
# MuJoCo numbers, but sums in another order (J qd, J^T W, the weighted kinetic energy,
# MuJoCo's gravity potential): its values differ from numpy's in the last bits (~1e-15 of
# each term's magnitude), which the five-point stencils amplify by up to ~128/(12 h) into
# dV/dt and the residual (observed worst ~1e-11 W on the shipped scenarios). The tolerance is
# the issue's 1e-10, in the fields' SI units [J, W, N, N m], and relative to a field's
# magnitude over the run where that exceeds 1 (a diverging run's powers reach 1e5 W; the
# rounding differences grow with them, ~1e-14 of that magnitude).
TOL = 1e-10


def _pair(tmp_path: Path, name: str, *overrides: str, **kw):
    s = load_scenario(name, [COMPILED, *overrides])
    a = run(s, out_dir=tmp_path / "compiled", compiled_monitor=True, **kw)
    b = run(s, out_dir=tmp_path / "python", compiled_monitor=False, **kw)
    return a, b


def _close(x, y, what: str) -> None:
    finite = np.abs(np.asarray(y, dtype=float))[np.isfinite(y)]
    scale = max(1.0, float(np.max(finite))) if finite.size else 1.0
    np.testing.assert_allclose(x, y, rtol=0, atol=TOL * scale, err_msg=what)


def _same_summary(x: object, y: object, key: str = "") -> None:
    """Summaries agree: verdicts, statuses, evidence and counts exactly, numbers to the
    fields' tolerance (they are maxima, means and ratios of the fields)."""
    if isinstance(x, dict) and isinstance(y, dict):
        assert x.keys() == y.keys(), key
        for k in x:
            if k != "wall_time_s":
                _same_summary(x[k], y[k], f"{key}.{k}")
    elif isinstance(x, list) and isinstance(y, list):
        assert len(x) == len(y), key
        for i, (u, v) in enumerate(zip(x, y, strict=True)):
            _same_summary(u, v, f"{key}[{i}]")
    elif isinstance(x, float) and isinstance(y, float):
        _close(x, y, key)
    else:
        assert json.dumps(x) == json.dumps(y), key


def _assert_agree(a, b) -> None:
    """The C-fed monitor against the reference: the copied MuJoCo quantities bit-identical,
    the computed ones to TOL, the audit's discrete outcomes (audited states, saturation)
    and the verdict identical; and the C audit really fed the compiled run (no state was
    recomputed in numpy unless it had to be, `EnergyMonitor._process`)."""
    ma, mb = a.monitor, b.monitor
    assert ma.n_observed == mb.n_observed
    assert ma.n_from_audit == ma.n_observed and mb.n_from_audit == 0
    assert ma.n_recomputed == (1 if ma.sampled else 0)  # sampled: state 0's torque
    for name in ("qpos", "qvel", "p", "R", "p_G", "R_G"):
        np.testing.assert_array_equal(getattr(ma, name), getattr(mb, name), err_msg=name)
    for name in mb.fields:
        _close(ma.fields[name], mb.fields[name], name)
    for name in ("W", "F_s", "tau", "speed"):
        _close(getattr(ma, name), getattr(mb, name), name)
    np.testing.assert_array_equal(ma.audited, mb.audited)
    np.testing.assert_array_equal(ma.saturated_joint, mb.saturated_joint)
    assert a.summary["verdict"] == b.summary["verdict"]
    _same_summary(a.summary, b.summary)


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
def test_compiled_monitor_agrees_with_python_monitor(tmp_path: Path, name: str) -> None:
    a, b = _pair(tmp_path, name, f"run.duration={SHIPPED[name]}")
    _assert_agree(a, b)
    if name.endswith("transport"):  # moving targets: P_ref is booked (and agrees)
        assert np.max(np.abs(a.monitor.fields["P_ref"])) > 0.01


@pytest.mark.parametrize(("term", "name"), TERM_CASES, ids=[f"{n[:2]}-{t}" for t, n in TERM_CASES])
def test_compiled_monitor_books_every_power_term_like_python(
    tmp_path: Path, term: str, name: str
) -> None:
    a, b = _pair(tmp_path, name, *TERMS[term], "run.duration=0.15")
    _assert_agree(a, b)
    assert np.max(np.abs(a.monitor.fields[term])) > 1e-3  # the term is exercised


class Interrupt:
    """One Ctrl-C at step ``at`` (progress is called every 100 steps and at the end)."""

    def __init__(self, at: int) -> None:
        self.at, self.pressed = at, False

    def __call__(self, step: int, total: int) -> None:
        if step >= self.at and not self.pressed:
            self.pressed = True
            raise KeyboardInterrupt


def test_a_jump_at_the_last_state_is_recomputed_against_its_own_setpoint(tmp_path: Path) -> None:
    """pp_step interrupted right at its step (t = 1 s): the last state belongs to the new
    segment, but the law (and so the C audit of that state, evaluated after the last step)
    still holds the old setpoint; the monitor redoes that one state in numpy and agrees
    with the reference, P_setpoint included."""
    s = load_scenario("pp_step", [COMPILED, "run.duration=1.05"])
    a = run(s, out_dir=tmp_path / "a", compiled_monitor=True, progress=Interrupt(1000))
    b = run(s, out_dir=tmp_path / "b", compiled_monitor=False, progress=Interrupt(1000))
    assert a.summary["status"] == "interrupted" and a.monitor.n_observed == 1001
    assert a.monitor.n_recomputed == 1 and a.monitor.segment[1000] == 1
    for name in b.monitor.fields:
        _close(a.monitor.fields[name], b.monitor.fields[name], name)
    assert b.monitor.fields["P_setpoint"][1000] != 0.0
    _same_summary(a.summary, b.summary)


def test_the_monitor_sensor_refuses_a_bad_configuration() -> None:
    """One line naming the field: p_G_home must be three numbers; the sensor needs the law
    plugin whose configuration it books."""
    xml = setup_run(load_scenario("pp_hold", [COMPILED])).scene.xml
    bad_home = xml.replace('p_G_home" value="', 'p_G_home" value="1 2 ', 1)
    with pytest.raises(ValueError, match=r"p_G_home.*must hold 3 finite numbers") as err:
        compile_model(bad_home)
    assert "\n" not in str(err.value)
    bare = with_monitor_sensor(
        "<mujoco><worldbody><body><joint/><geom size='0.1'/></body></worldbody></mujoco>",
        np.zeros(3),
    )
    with pytest.raises(ValueError, match=r"needs exactly one dualarm\.law plugin instance"):
        compile_model(bare)


def test_compiled_monitor_on_implicitfast(tmp_path: Path) -> None:
    a, b = _pair(tmp_path, "pp_step", "run.duration=1.05", 'model.integrator="implicitfast"')
    _assert_agree(a, b)


def _messages(path: Path) -> dict[str, list[tuple[int, bytes]]]:
    """Every message of the MCAP, by topic: (log time [ns], raw payload bytes)."""
    out: dict[str, list[tuple[int, bytes]]] = {}
    with open(path, "rb") as f:
        for _, channel, message in make_reader(f).iter_messages():
            out.setdefault(channel.topic, []).append((message.log_time, bytes(message.data)))
    return out


# /monitor and /control columns both monitors take from the same numbers by the same code.
EXACT = {
    "/monitor": ("audited", "energy_mujoco_kinetic", "P_setpoint", "P_constraint"),
    "/control": ("pose_error_leader", "pose_error_follower", "qpos", "qvel", "saturated",
                 "sensor_wrench_seen"),
}  # fmt: skip


def test_mcap_payloads_agree(tmp_path: Path) -> None:
    """Every topic but /monitor and /control (/tf, /scene...): byte-identical payloads. Those
    two carry the computed fields, whose bytes differ in the last bits (another summation
    order, see TOL): decoded, the columns in EXACT are bit-identical, the rest agree to
    TOL, at the same log times."""
    a, b = _pair(
        tmp_path,
        "sampled_delay",
        "run.duration=0.1",
        sinks=lambda setup, d: make_recorder(setup, d, rerun="off", mcap=True),
    )
    ma, mb = _messages(a.run_dir / "run.mcap"), _messages(b.run_dir / "run.mcap")
    assert len(ma["/monitor"]) == a.monitor.n_observed and len(ma["/tf"]) > 1
    assert ma.keys() == mb.keys()
    for topic in ma:
        if topic in EXACT:
            assert [t for t, _ in ma[topic]] == [t for t, _ in mb[topic]], topic
        else:
            assert ma[topic] == mb[topic], topic
    ra, rb = read_run(a.run_dir / "run.mcap"), read_run(b.run_dir / "run.mcap")
    assert [n for n, _ in MONITOR_FIELDS] == list(ra.header.field_slices("/monitor"))
    for topic, exact in EXACT.items():
        for name in ra.header.field_slices(topic):
            x, y = ra.field(topic, name), rb.field(topic, name)
            if name in exact:
                np.testing.assert_array_equal(x, y, err_msg=f"{topic} {name}")
            else:
                _close(x, y, f"{topic} {name}")


def test_divergence_and_interrupt_observe_the_same_states(tmp_path: Path) -> None:
    power = "testing.joint_power_injection=50"
    a, b = _pair(tmp_path / "div", "pp_hold", "run.duration=1.0", power)
    assert a.summary["status"] == "diverged"
    _assert_agree(a, b)

    s = load_scenario("pp_hold", [COMPILED, "run.duration=1.0"])
    a = run(s, out_dir=tmp_path / "ia", compiled_monitor=True, progress=Interrupt(200))
    b = run(s, out_dir=tmp_path / "ib", compiled_monitor=False, progress=Interrupt(200))
    assert a.summary["status"] == "interrupted" and a.monitor.n_observed == 201
    _assert_agree(a, b)
