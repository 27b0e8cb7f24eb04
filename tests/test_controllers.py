"""Controller plugins, the laws' equilibria, execution modes and torque limits (physics runs).

Runs are shortened with ``--set``-style overrides and record nothing (``run`` without sinks),
so the whole file takes about 8 s on two cores.
"""

from __future__ import annotations

import importlib.metadata
import itertools
import sys
from collections.abc import Callable
from importlib.metadata import EntryPoint
from pathlib import Path

import mujoco
import numpy as np
import pytest

from dualarm_sim.build import setup_run
from dualarm_sim.controllers import (
    ENTRY_POINT_GROUP,
    UnknownControllerError,
    available_controllers,
    controller_class,
)
from dualarm_sim.controllers.base import Controller
from dualarm_sim.controllers.execution import ContinuousStepper, SampledStepper, control_callback
from dualarm_sim.controllers.position_force import PositionForce
from dualarm_sim.controllers.position_position import PositionPosition
from dualarm_sim.runner import CONTROL_FIELDS, RunResult, run
from dualarm_sim.scenario import Scenario, ScenarioError, load_scenario

Step = Callable[[mujoco.MjModel, mujoco.MjData, Controller], None]


def scenario(name: str, *overrides: str) -> Scenario:
    return load_scenario(name, list(overrides))


def _state(d: mujoco.MjData) -> bytes:
    """The physical state (qpos, qvel, ctrl, time) as bytes, for bit-exact comparisons."""
    return d.qpos.tobytes() + d.qvel.tobytes() + d.ctrl.tobytes() + np.float64(d.time).tobytes()


def final_state(result: RunResult) -> bytes:
    return _state(result.setup.data)


# ------------------------------------------------------------------------------- plugins
def test_pp_and_pf_are_found_through_the_entry_point_group() -> None:
    eps = {ep.name: ep for ep in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP)}
    assert eps["pp"].value == "dualarm_sim.controllers.position_position:PositionPosition"
    assert eps["pf"].value == "dualarm_sim.controllers.position_force:PositionForce"
    assert controller_class("pp") is PositionPosition
    assert controller_class("pf") is PositionForce
    registry = available_controllers()
    assert registry["pp"] is PositionPosition and registry["pf"] is PositionForce
    assert (PositionPosition.lyapunov, PositionForce.lyapunov) == ("pp", "pf")


def test_builtins_have_no_hardcoded_fallback(monkeypatch: pytest.MonkeyPatch) -> None:
    """PP is registered like any plugin: with no entry points, even "pp" is unknown."""
    monkeypatch.setattr("dualarm_sim.controllers.entry_points", lambda group: [])
    with pytest.raises(UnknownControllerError, match=r"registered: \(none: is the package"):
        controller_class("pp")


PLUGIN_SOURCE = '''
from dualarm_sim.controllers.position_position import PositionPosition

CALLS = []


class Mirror(PositionPosition):
    """A third-party law: the PP law, counting its calls as MuJoCo's control callback."""

    name = "mirror"
    description = "test plugin: PP law with a call counter"
    vectorised = False  # the base class's default, as a plugin written elsewhere would have

    def __call__(self, model, data):
        CALLS.append(data.time)
        super().__call__(model, data)
'''


@pytest.fixture
def third_party_plugin(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    """An installed third-party distribution (a dist-info on sys.path) registering "mirror"."""
    site = tmp_path / "site"
    dist = site / "dualarm_thirdparty-0.1.dist-info"
    dist.mkdir(parents=True)
    (site / "dualarm_thirdparty.py").write_text(PLUGIN_SOURCE)
    (dist / "METADATA").write_text(
        "Metadata-Version: 2.1\nName: dualarm-thirdparty\nVersion: 0.1\n"
    )
    (dist / "entry_points.txt").write_text(
        f"[{ENTRY_POINT_GROUP}]\nmirror = dualarm_thirdparty:Mirror\n"
    )
    monkeypatch.syspath_prepend(str(site))  # also invalidates the import caches
    yield
    sys.modules.pop("dualarm_thirdparty", None)


def test_third_party_plugin_has_no_compiled_backend(third_party_plugin) -> None:
    """A Python plugin runs on the python backend: auto picks it (saying why), "compiled" is
    refused naming the field."""
    setup = setup_run(scenario("pp_hold", 'controller.strategy="mirror"', "run.duration=0.01"))
    assert setup.backend == "python" and "no compiled law" in setup.backend_reason
    with pytest.raises(ScenarioError, match=r"controller\.backend.*no compiled law") as err:
        setup_run(
            scenario("pp_hold", 'controller.strategy="mirror"', "controller.backend=compiled")
        )
    assert err.value.field == "controller.backend"


def test_third_party_plugin_is_usable_by_strategy(third_party_plugin, tmp_path: Path) -> None:
    """A plugin of another distribution runs through controller.strategy; being the PP law, it
    must reproduce the pp run bit for bit (which also shows nothing else depends on the name)."""
    over = ("run.duration=0.2",)
    mirror = run(scenario("pp_hold", *over, 'controller.strategy="mirror"'), out_dir=tmp_path / "m")
    calls = sys.modules["dualarm_thirdparty"].CALLS
    # continuous RK4: the plugin is MuJoCo's callback, evaluated at the 4 stages of each step
    assert len(calls) == 4 * 200
    assert type(mirror.setup.controller).__name__ == "Mirror"
    assert mirror.summary["strategy"] == "mirror" and mirror.summary["status"] == "completed"
    # third-party plugins run on the python backend; bit for bit against the same backend
    assert mirror.setup.backend == "python"
    pp = run(scenario("pp_hold", *over, "controller.backend=python"), out_dir=tmp_path / "p")
    assert final_state(mirror) == final_state(pp)
    assert mirror.summary["final_sensor_force_N"] == pp.summary["final_sensor_force_N"]


def test_unknown_strategy_is_refused_listing_registered_names(
    third_party_plugin, tmp_path: Path
) -> None:
    with pytest.raises(ScenarioError) as info:
        run(scenario("pp_hold", 'controller.strategy="nope"'), out_dir=tmp_path / "run")
    assert info.value.field == "controller.strategy"
    names = sorted(ep.name for ep in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP))
    assert {"mirror", "pf", "pp"} <= set(names)
    assert str(info.value) == (
        f"controller.strategy: unknown controller 'nope'; registered: {', '.join(names)}"
    )
    assert not (tmp_path / "run").exists()


def test_broken_plugin_does_not_stop_other_strategies(monkeypatch: pytest.MonkeyPatch) -> None:
    """Only the requested entry point is loaded: a third-party plugin that fails to import (or
    is not a Controller) breaks only itself."""
    real = list(importlib.metadata.entry_points(group=ENTRY_POINT_GROUP))
    broken = EntryPoint("broken", "no_such_module_dualarm:Law", ENTRY_POINT_GROUP)
    wrong = EntryPoint("wrong", "collections:OrderedDict", ENTRY_POINT_GROUP)
    monkeypatch.setattr(
        "dualarm_sim.controllers.entry_points", lambda group: [*real, broken, wrong]
    )
    assert controller_class("pp") is PositionPosition
    with pytest.raises(ModuleNotFoundError, match="no_such_module_dualarm"):
        controller_class("broken")
    with pytest.raises(TypeError, match="'wrong' = collections:OrderedDict is not a Controller"):
        controller_class("wrong")


# ------------------------------------------------------------------------ control callback
def test_control_callback_restores_the_previous_callback() -> None:
    setup = setup_run(scenario("pp_hold"))  # a leader velocity kick: the law's output is not 0
    m, d, ctrl = setup.scene.model, setup.data, setup.controller

    def foreign(model: mujoco.MjModel, data: mujoco.MjData) -> None:
        pass

    mujoco.set_mjcb_control(foreign)
    with control_callback(ctrl):
        assert mujoco.get_mjcb_control() is ctrl
        mujoco.mj_forward(m, d)  # the installed law writes ctrl inside the step's forward pass
        expected = np.zeros(m.nu)
        for arm in setup.scene.arms:
            expected[arm.ctrl_adr] = ctrl.evaluate(m, d).tau[arm.dof_adr]
        assert np.any(expected != 0) and np.array_equal(d.ctrl, expected)
    assert mujoco.get_mjcb_control() is foreign
    with pytest.raises(RuntimeError, match="inside"), control_callback(ctrl):
        raise RuntimeError("raised inside the block")
    assert mujoco.get_mjcb_control() is foreign
    with control_callback(None):
        assert mujoco.get_mjcb_control() is None
    assert mujoco.get_mjcb_control() is foreign
    mujoco.set_mjcb_control(None)


def test_runs_restore_the_callback_and_sampled_mode_ignores_a_foreign_one(tmp_path: Path) -> None:
    """A sampled run holds its own output: a foreign global callback (which would overwrite
    ctrl at every RK4 stage) must neither run nor change the result, and is restored after."""
    calls: list[int] = []

    def foreign(model: mujoco.MjModel, data: mujoco.MjData) -> None:
        calls.append(1)
        data.ctrl[:] = 5.0

    over = ("run.duration=0.1", 'controller.mode="sampled"', "controller.rate_hz=500")
    clean = run(scenario("pp_hold", *over), out_dir=tmp_path / "clean")
    mujoco.set_mjcb_control(foreign)
    try:
        dirty = run(scenario("pp_hold", *over), out_dir=tmp_path / "dirty")
        assert mujoco.get_mjcb_control() is foreign
        cont = run(scenario("pp_hold", "run.duration=0.1"), out_dir=tmp_path / "cont")
        assert mujoco.get_mjcb_control() is foreign
    finally:
        mujoco.set_mjcb_control(None)
    assert calls == []
    assert final_state(dirty) == final_state(clean)
    assert cont.summary["status"] == "completed"


# ------------------------------------------------------------------------------ equilibria
def test_pp_squeeze_equilibrium(tmp_path: Path) -> None:
    """THEORY 5: |F_int| = ks kp delta / (kp + 2 ks), along the load axis.

    Tolerance 1e-5 relative on the whole force vector: the equilibrium is a fixed point of
    the RK4 map (no integration error at rest) and the home IK is solved to 1e-12, so what is
    left after 4 s is the decaying transient, 3.5e-6 relative here."""
    s = scenario("pp_squeeze", "run.duration=4.0")
    r = run(s, out_dir=tmp_path)
    ks, kp, delta = s.model.ks, s.controller.kp[0], s.targets.squeeze
    expected = ks * kp * delta / (kp + 2 * ks)  # 4.762 N
    u = r.setup.home.u
    F = np.array(r.summary["final_sensor_force_N"])
    assert r.summary["final_internal_force_N"] == pytest.approx(expected, rel=1e-5)
    assert np.linalg.norm(F - expected * u) <= 1e-5 * expected
    # the internal force is not the naive ks*delta (= 100 N): both arms' PD springs yield
    assert expected < 0.05 * ks * delta


PF_TOL = 1e-5  # relative, see test_pf_equilibrium


@pytest.mark.parametrize(
    "kf",
    [
        pytest.param((1.0, 1.0, 1.0), id="isotropic"),
        pytest.param((3.0, 0.5, 0.5), id="anisotropic"),
    ],
)
def test_pf_equilibrium(tmp_path: Path, kf: tuple[float, float, float]) -> None:
    """PF steady state (derived here, THEORY 3 and 5).

    At a follower equilibrium (qd = qdd = 0, gravity compensated) its joint balance is
    J2^T (W2 + F_s) = 0, and J2 is invertible, so W2 = -F_s. With W2 = Kf (F_d - F_c) and
    F_c = -F_s this is Kf (F_d - F_c) = F_c, i.e. F_c = Kf/(1 + Kf) F_d per component (Kf
    diagonal in world axes), and the sensed force F_s = -F_c. F_d = -force * u (paper sign,
    positive squeezes), so F_s = Kf/(1 + Kf) * force * u componentwise, and the torque, whose
    desired value is 0, settles at 0. The follower's own damping does not enter: the
    equilibrium is the same with or without `follower_kv`.

    The paper's law alone is used (follower_kv = 0): the follower is damped only through the
    load, so it converges slowly, but 7 s of simulated time (about 2 s of wall time) is enough
    for the transient to drop below 1e-6 relative; 1e-5 keeps a margin of ~10 (runs are
    deterministic, so the margin only guards against changes of the law). Torque tolerance:
    1e-5 * |F*| * load_length, the same relative size turned into a moment about the lever
    the force acts on.

    Anisotropic kf (the load axis u is world x): the squeeze must follow kf_x alone
    (3/4 * 10 N = 7.5 N), not the mean gain the torque rows use (which would give 5.7 N).
    """
    s = scenario("pf_hold", "run.duration=7.0", f"controller.kf={list(kf)}")
    r = run(s, out_dir=tmp_path)
    assert r.summary["status"] == "completed"
    assert s.controller.follower_kv == 0.0 and s.controller.follower_kv_rot == 0.0
    k, u, force = np.array(kf), r.setup.home.u, s.controller.force_desired
    assert abs(u[0]) > 1 - 1e-9  # the load axis is world x at home
    F_expected = k / (1 + k) * force * u
    F_star = float(F_expected @ u)
    F = np.array(r.summary["final_sensor_force_N"])
    T = np.array(r.summary["final_sensor_torque_Nm"])
    assert np.linalg.norm(F - F_expected) <= PF_TOL * abs(F_star)
    assert r.summary["final_internal_force_N"] == pytest.approx(F_star, rel=PF_TOL)
    assert np.linalg.norm(T) <= PF_TOL * abs(F_star) * s.model.load_length
    # force-P control leaves a steady-state error: the force is not F_d
    assert abs(F_star - force) > 0.2 * force


# ------------------------------------------------------------------------- execution modes
def _manual(s: Scenario, step: Step) -> mujoco.MjData:
    """Step a fresh setup of `s` by hand with `step`, no callback installed: the reference."""
    setup = setup_run(s)
    m, d, c = setup.scene.model, setup.data, setup.controller
    h = m.opt.timestep
    for k in range(setup.n_steps):
        c.set_time(k * h)
        step(m, d, c)
    return d


def _split_step(m: mujoco.MjModel, d: mujoco.MjData, c: Controller) -> None:
    mujoco.mj_step1(m, d)
    c.write(d, c.evaluate(m, d).tau)
    mujoco.mj_step2(m, d)


def _kinematics_then_step(m: mujoco.MjModel, d: mujoco.MjData, c: Controller) -> None:
    mujoco.mj_fwdPosition(m, d)
    mujoco.mj_fwdVelocity(m, d)
    c.write(d, c.evaluate(m, d).tau)
    mujoco.mj_step(m, d)


def _sampled(integrator: str, dt: float = 1e-3, rate: float | None = None, dur: float = 0.2):
    return scenario(
        "pp_hold",
        f"run.duration={dur}",
        f'model.integrator="{integrator}"',
        f"model.timestep={dt}",
        'controller.mode="sampled"',
        f"controller.rate_hz={1 / dt if rate is None else rate}",
        # these tests pin SampledStepper's semantics bit for bit (its python implementation;
        # tests/test_native.py ties the compiled digital controller to it)
        "controller.backend=python",
    )


@pytest.mark.parametrize("integrator", ["Euler", "implicitfast"])
def test_sampled_every_step_is_the_split_step_and_the_continuous_law(
    tmp_path: Path, integrator: str
) -> None:
    """Sampled at rate = 1/dt with no delay, under Euler/implicitfast, is bit-identical to the
    split-step reference (mj_step1, ctrl, mj_step2) and to the continuous mode: with one
    forward pass per step, both evaluate the law once at the start of the step."""
    s = _sampled(integrator)
    r = run(s, out_dir=tmp_path / "s")
    assert isinstance(r.setup.stepper, SampledStepper) and r.setup.stepper.period_steps == 1
    assert final_state(r) == _state(_manual(s, _split_step))
    cont = run(
        # bit for bit against the same (python) law; tests/test_native.py ties the backends
        scenario(
            "pp_hold", "run.duration=0.2", f'model.integrator="{integrator}"',
            "controller.backend=python",
        ),
        out_dir=tmp_path / "c",
    )  # fmt: skip
    assert isinstance(cont.setup.stepper, ContinuousStepper)
    assert final_state(cont) == final_state(r)


def test_sampled_rk4_is_a_true_rk4_step_not_the_split_step(tmp_path: Path) -> None:
    """MuJoCo's split step silently falls back to Euler under RK4 (MUJOCO_NOTES): the sampled
    stepper must instead compute kinematics, sample, then take a real RK4 mj_step."""
    s = _sampled("RK4")
    r = run(s, out_dir=tmp_path)
    assert final_state(r) == _state(_manual(s, _kinematics_then_step))
    split = _manual(s, _split_step)
    # the split step under RK4 is exactly Euler ...
    assert _state(split) == _state(_manual(_sampled("Euler"), _split_step))
    # ... and is not what the sampled RK4 run did (first-order vs fourth-order, 200 steps)
    assert np.max(np.abs(split.qpos - r.setup.data.qpos)) > 1e-6


def _gap(a: RunResult, b: RunResult) -> tuple[float, float]:
    """Max final joint-position difference [rad] and sensor-force difference [N]."""
    dq = float(np.max(np.abs(a.setup.data.qpos - b.setup.data.qpos)))
    fa, fb = (np.array(x.summary["final_sensor_force_N"]) for x in (a, b))
    return dq, float(np.max(np.abs(fa - fb)))


def test_sampled_converges_to_continuous_first_order_in_the_rate(tmp_path: Path) -> None:
    """Same integrator (RK4) and dt (0.5 ms): zero-order hold at 500, 1000, 2000 Hz against
    the continuous law. The hold's error is first order in the period, so each doubling of the
    rate halves the gap; "roughly" = ratio in [1.7, 2.3] (measured 2.0), for the joint state
    and the sensor force. 0.3 s of a kicked pp_hold keeps the arms moving throughout."""
    base = ("run.duration=0.3", "model.timestep=0.0005")
    cont = run(scenario("pp_hold", *base), out_dir=tmp_path / "c")
    gaps = []
    for rate in (500, 1000, 2000):
        s = scenario("pp_hold", *base, 'controller.mode="sampled"', f"controller.rate_hz={rate}")
        gaps.append(_gap(run(s, out_dir=tmp_path / f"s{rate}"), cont))
    for (q0, f0), (q1, f1) in itertools.pairwise(gaps):
        assert 1.7 <= q0 / q1 <= 2.3 and 1.7 <= f0 / f1 <= 2.3, gaps
    assert gaps[-1][0] > 0  # RK4 stages see the held torque, not the law: never identical


def test_sampled_every_step_approaches_the_continuous_time_loop(tmp_path: Path) -> None:
    """Sampled at rate = 1/dt (1000 Hz at dt 1 ms, 2000 Hz at 0.5 ms) with Euler and
    implicitfast, against the continuous law integrated by RK4 at 0.25 ms (the paper's
    continuous-time system, its own error ~1e-10 here): the gap shrinks first order
    (ratio in [1.7, 2.3], measured 2.0) as the rate goes up."""
    ref = run(
        scenario("pp_hold", "run.duration=0.3", "model.timestep=0.00025"), out_dir=tmp_path / "r"
    )
    for integrator in ("Euler", "implicitfast"):
        gaps = [
            _gap(
                run(_sampled(integrator, dt, dur=0.3), out_dir=tmp_path / f"{integrator}{dt}"), ref
            )
            for dt in (1e-3, 5e-4)
        ]
        (q0, f0), (q1, f1) = gaps
        assert 1.7 <= q0 / q1 <= 2.3 and 1.7 <= f0 / f1 <= 2.3, (integrator, gaps)


# --------------------------------------------------------------------------- torque limits
def _control_slices() -> dict[str, slice]:
    out, o = {}, 0
    for name, width in CONTROL_FIELDS:
        out[name] = slice(o, o + width)
        o += width
    return out


class _Probe:
    """A recorder stand-in: keeps /control rows and, after every physics step, the actuator
    torques MuJoCo applied (it wraps the run's stepper)."""

    def __init__(self, setup) -> None:
        self.rows: list[np.ndarray] = []
        self.steps: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        self.status = None
        stepper, d = setup.stepper, setup.data
        inner = stepper.step

        def step(model, data, k):
            inner(model, data, k)
            # the commanded torque: actuator_force (= ctrl for the python backend's motors,
            # the law plugin's output on the compiled backend), before the joint clamp
            force = d.actuator_force.copy()
            self.steps.append((d.qfrc_actuator.copy(), force, d.qfrc_gravcomp.copy()))

        stepper.step = step

    def pose_due(self, t_ns: int) -> bool:
        return False

    def append_pose(self, t_ns: int, poses: np.ndarray) -> None:
        raise AssertionError("no poses were asked for")

    def append_block(self, t_ns: np.ndarray, rows: dict[str, np.ndarray]) -> None:
        self.rows.extend(rows["/control"].copy())

    def close(self, status: str) -> None:
        self.status = status


def test_torque_limits_are_honoured_and_saturation_counted(tmp_path: Path) -> None:
    """Stiff gains and a hard kick on both arms push the commanded torque past the UR5e limits
    (150 / 28 N m): saturation is counted and MuJoCo's applied joint torque never exceeds them.

    Euler, so each step has exactly one forward pass and qfrc_actuator, ctrl and the gravity
    compensation after the step all belong to it. Tolerance 1e-9 N m on the clamp relation:
    it is a sum and a clip of the same doubles (round-off ~1e-13)."""
    s = scenario(
        "pp_hold",
        "run.duration=0.3",
        'model.integrator="Euler"',
        "controller.kp=20000",
        "controller.kv=300",
        "initial.leader_qvel=[1.0, -1.0, 1.0, 2.0, 2.0, 2.0]",
        "initial.follower_qvel=[-1.0, 1.0, -1.0, -2.0, 2.0, -2.0]",
    )
    probes: list[_Probe] = []

    def sinks(setup, run_dir):
        probes.append(_Probe(setup))
        return probes[-1]

    # the probe wraps the stepper's per-step call: the runner's per-step loop
    r = run(s, out_dir=tmp_path, sinks=sinks, step_blocks=False)
    (probe,) = probes
    scene = r.setup.scene
    limit, dofs = np.zeros(scene.model.nv), []
    for arm in scene.arms:
        limit[arm.dof_adr] = arm.torque_limit
        dofs.append(arm.dof_adr)
    assert sorted(set(limit)) == [28.0, 150.0]
    assert r.summary["status"] == "completed" and probe.status == "completed"
    assert len(probe.steps) == r.setup.n_steps == 300 and len(probe.rows) == 301
    commanded_over = 0
    for qfrc, force, grav in probe.steps:
        total = grav.copy()
        for arm in scene.arms:
            total[arm.dof_adr] += force[arm.actuator_ids]
        commanded_over += bool(np.any(np.abs(total) > limit))
        assert np.all(np.abs(qfrc) <= limit)
        np.testing.assert_allclose(qfrc, np.clip(total, -limit, limit), rtol=0, atol=1e-9)
    # logged torques (/control tau) obey the limits, and the flags say where they bind
    sl = _control_slices()
    tau = np.array([row[sl["tau"]] for row in probe.rows])
    flags = np.array([row[sl["saturated"]] for row in probe.rows]) > 0
    assert np.all(np.abs(tau) <= limit)
    assert np.all(np.isclose(np.abs(tau[flags]), np.broadcast_to(limit, tau.shape)[flags]))
    # saturated_steps counts the post-step states with any joint clamped (state 0 excluded)
    assert r.summary["saturated_steps"] == int(flags[1:].any(axis=1).sum()) > 10
    # the physics saw the same number of clamped steps (each step applies the law of the
    # state before it, i.e. states 0 .. n-1)
    assert commanded_over == int(flags[:-1].any(axis=1).sum())
