"""The compiled backend (dualarm_sim/native): the engine-plugin law agrees with the Python
reference on random states and on every shipped continuous scenario, linearises and rolls out
like it, is configured from the MJCF with clear refusals, and falls back when missing.

Tolerances: the two backends evaluate the same ~300 floating-point operations in different
orders (numpy's einsum against C loops), so control outputs agree to round-off (~1e-15
relative); 1e-12 relative leaves margin and still catches any wrong term (a missing term is
>= 1e-6 relative here). Trajectories: round-off amplified by the closed loop over 0.3-0.5 s
stays ~1e-13 relative; 1e-9 (the issue's bound) is four decades below a real change.
"""

from __future__ import annotations

import os
import subprocess
import sys

import mujoco
import numpy as np
import pytest
from mujoco import rollout

from dualarm_sim.build import setup_run
from dualarm_sim.controllers.execution import control_callback
from dualarm_sim.controllers.noise import gaussian6, stream_base
from dualarm_sim.controllers.references import Setpoint
from dualarm_sim.linearize import linearize
from dualarm_sim.native import loader
from dualarm_sim.native.backend import CompiledStepper, compile_model, write_setpoint
from dualarm_sim.native.mjcf import flat_setpoint
from dualarm_sim.runner import run
from dualarm_sim.scenario import ScenarioError, list_scenarios, load_scenario

SHIPPED = [name for name, _ in list_scenarios()]
REL_OUTPUT = 1e-12  # see the module docstring
REL_TRAJECTORY = 1e-9
ROUND_OFF_METRICS = ("audit_residual_rel", "mujoco_energy_mismatch")
_PATH = (
    "targets.path=[{t = 0.05, offset = [0.0, 0.0, 0.0]}, {t = 0.15, offset = [0.0, 0.0, 0.03]},"
    " {t = 0.25, offset = [0.0, 0.03, 0.03], angle = -0.1}]"
)
# Shortened shipped scenarios with their events inside the run (as tests/test_runner.py).
SHORT: dict[str, tuple[str, ...]] = {
    "pf_force_step": ("controller.force_steps=[{t = 0.15, force = 20.0}]",),
    "pp_step": ("targets.steps=[{t = 0.15, offset = [0.0, 0.0, 0.05]}]",),
    "pf_stiff_sensor": ("run.duration=0.06",),  # 0.2 ms steps: 300 of them
    # the load path moving (lift, carry and turn) inside the 0.3 s, and at rest at the end
    "pp_transport": (_PATH,),
    "pf_transport": (_PATH,),
}


def _pair(name: str, *extra: str):
    """setup_run of the same scenario on both backends (python, compiled)."""
    over = ["run.duration=0.3", *SHORT.get(name, ()), *extra]
    return tuple(
        setup_run(load_scenario(name, [*over, f"controller.backend={b}"]))
        for b in ("python", "compiled")
    )


def _random_setpoint(rng: np.random.Generator, sp: Setpoint) -> Setpoint:
    def rot(R: np.ndarray) -> np.ndarray:  # R turned by a random ~0.35 rad (Rodrigues)
        w = rng.normal(0, 0.2, 3)
        theta = float(np.linalg.norm(w))
        k = w / theta
        K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
        return (np.eye(3) + np.sin(theta) * K + (1 - np.cos(theta)) * K @ K) @ R

    return Setpoint(
        p_1d=sp.p_1d + rng.normal(0, 0.02, 3),
        R_1d=rot(sp.R_1d),
        p_2d=sp.p_2d + rng.normal(0, 0.02, 3),
        R_2d=rot(sp.R_2d),
        F_d=rng.normal(0, 10, 6),
    )


@pytest.mark.parametrize(
    ("strategy", "extra"),
    [
        ("pp", ()),
        ("pf", ("controller.follower_kv=20", "controller.follower_kv_rot=2")),
        ("pp", ("testing.joint_power_injection=0.5", "controller.kp=[800, 900, 1000]")),
        ("pf", ("controller.kf=[0.5, 1.0, 2.0]",)),
    ],
)
def test_control_outputs_agree_on_random_states(strategy: str, extra: tuple[str, ...]) -> None:
    """tau from the plugin (actuator_force after mj_forward) equals Controller.evaluate's on
    100 seeded random states and setpoints, to REL_OUTPUT relative."""
    py, cc = _pair("pp_hold", f"controller.strategy={strategy}", *extra)
    assert (py.backend, cc.backend) == ("python", "compiled")
    rng = np.random.default_rng(10)
    mp, mc = py.scene.model, cc.scene.model
    dp, dc = mujoco.MjData(mp), mujoco.MjData(mc)
    assert isinstance(cc.stepper, CompiledStepper)
    act = np.concatenate([a.actuator_ids for a in cc.scene.arms])
    dof = np.concatenate([a.dof_adr for a in cc.scene.arms])
    worst = 0.0
    for _ in range(100):
        qpos = cc.scene.q_home + rng.normal(0, 0.15, mc.nq)
        qvel = rng.normal(0, 0.5, mc.nv)
        sp = _random_setpoint(rng, cc.controller.setpoint)
        for d in (dp, dc):
            d.qpos[:], d.qvel[:] = qpos, qvel
        cc.stepper.write_setpoint(dc, sp)
        mujoco.mj_forward(mc, dc)
        mujoco.mj_fwdPosition(mp, dp)
        mujoco.mj_fwdVelocity(mp, dp)
        tau = py.controller.evaluate(mp, dp, sp).tau
        compiled = dc.actuator_force[act]
        err = np.max(np.abs(compiled - tau[dof])) / np.max(np.abs(tau))
        worst = max(worst, err)
    assert worst <= REL_OUTPUT, worst


@pytest.mark.parametrize("name", ["pp_transport", "pf_transport"])
def test_plugin_carries_the_setpoint_along_the_path(name: str) -> None:
    """On 60 seeded random states, segment setpoints and times before, along and after the
    load path: the plugin's tau equals Controller.evaluate's at data.time (which carries the
    setpoint along the path) to REL_OUTPUT; with the setpoint written as fixed
    (backend.write_setpoint, as linearize and the monitor's scratch do) it equals the law on
    the setpoint as written. Along the path the two differ by > 1e-3 relative, so a plugin
    ignoring the path (or the flag) fails."""
    py, cc = _pair(name, _PATH)
    rng = np.random.default_rng(15)
    mp, mc = py.scene.model, cc.scene.model
    dp, dc = mujoco.MjData(mp), mujoco.MjData(mc)
    assert isinstance(cc.stepper, CompiledStepper) and py.controller.follow_path
    act = np.concatenate([a.actuator_ids for a in cc.scene.arms])
    dof = np.concatenate([a.dof_adr for a in cc.scene.arms])
    worst_moving = worst_fixed = 0.0
    moved = 0
    for _ in range(60):
        qpos = cc.scene.q_home + rng.normal(0, 0.15, mc.nq)
        qvel = rng.normal(0, 0.5, mc.nv)
        sp = _random_setpoint(rng, cc.controller.setpoint)
        t = float(rng.uniform(0.0, 0.35))  # _PATH moves from 0.05 s to 0.25 s
        for d in (dp, dc):
            d.qpos[:], d.qvel[:], d.time = qpos, qvel, t
        mujoco.mj_fwdPosition(mp, dp)
        mujoco.mj_fwdVelocity(mp, dp)
        py.controller.setpoint = sp
        tau_moving = py.controller.evaluate(mp, dp).tau[dof]
        tau_fixed = py.controller.evaluate(mp, dp, sp).tau[dof]
        scale = np.max(np.abs(tau_moving))
        cc.stepper.write_setpoint(dc, sp)
        mujoco.mj_forward(mc, dc)
        worst_moving = max(
            worst_moving, np.max(np.abs(dc.actuator_force[act] - tau_moving)) / scale
        )
        write_setpoint(mc, dc, sp)
        mujoco.mj_forward(mc, dc)
        worst_fixed = max(worst_fixed, np.max(np.abs(dc.actuator_force[act] - tau_fixed)) / scale)
        moved += bool(0.06 < t and np.max(np.abs(tau_moving - tau_fixed)) > 1e-3 * scale)
    assert worst_moving <= REL_OUTPUT, worst_moving
    assert worst_fixed <= REL_OUTPUT, worst_fixed
    assert moved >= 30  # most of the 60 times fall where the path has moved the targets


def test_reset_restores_the_configured_setpoint() -> None:
    """mj_resetData (which zeroes userdata) puts the plugin state back to the initial setpoint;
    mj_getState/mj_setState carry the active one."""
    _, cc = _pair("pp_step")
    m, d = cc.scene.model, cc.data
    first = flat_setpoint(cc.controller.references.setpoints[0])
    np.testing.assert_array_equal(cc.stepper.setpoint_in(d), first)
    later = cc.controller.references.setpoints[1]
    cc.stepper.write_setpoint(d, later)
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    state = np.zeros(mujoco.mj_stateSize(m, spec))
    mujoco.mj_getState(m, d, state, spec)
    mujoco.mj_resetData(m, d)
    np.testing.assert_array_equal(cc.stepper.setpoint_in(d), first)
    mujoco.mj_setState(m, d, state, spec)
    np.testing.assert_array_equal(cc.stepper.setpoint_in(d), flat_setpoint(later))


def _metrics(summary: dict) -> dict[str, float]:
    out = {}
    for key, value in summary.items():
        if key in ("wall_time_s", "backend", "backend_reason"):
            continue
        if isinstance(value, bool | str) or value is None:
            out[key] = value
        elif isinstance(value, int | float):
            out[key] = float(value)
        elif isinstance(value, list) and all(isinstance(v, float) for v in value):
            out.update({f"{key}.{i}": v for i, v in enumerate(value)})
        elif isinstance(value, dict):
            out.update({f"{key}.{k}": v for k, v in value.items()})
    return out


# Every shipped scenario runs compiled, moving references (targets.path) included: the plugin
# carries the setpoint along the load path at each forward pass's time (law_path.h).
COMPILED = SHIPPED
PATH_SCENARIOS = [n for n in SHIPPED if load_scenario(n).targets.path]


def test_a_path_scenario_picks_the_compiled_backend() -> None:
    """auto runs a path scenario compiled, with the path configured into the plugin."""
    assert sorted(PATH_SCENARIOS) == ["pf_transport", "pp_transport"]
    for name in PATH_SCENARIOS:
        setup = setup_run(load_scenario(name, ["run.duration=0.01"]))
        assert setup.backend == "compiled", setup.backend_reason
        assert 'key="path_times" value="0.0 1.0 2.0 3.5"' in setup.scene.xml


@pytest.mark.parametrize("name", COMPILED)
def test_shipped_scenario_runs_alike_on_both_backends(name: str, tmp_path) -> None:
    """Every shipped scenario, shortened (sampled, delayed and noisy ones included):
    trajectories (the monitor's qpos, qvel, W, tau) and summary metrics agree to
    REL_TRAJECTORY (relative to each series' scale)."""
    results = {}
    for b in ("python", "compiled"):
        over = ["run.duration=0.3", *SHORT.get(name, ()), f"controller.backend={b}"]
        s = load_scenario(name, over)
        results[b] = run(s, out_dir=tmp_path / b)
        assert results[b].summary["backend"] == b
    mp, mc = results["python"].monitor, results["compiled"].monitor
    for series in ("qpos", "qvel", "W", "tau"):
        a, b = getattr(mp, series), getattr(mc, series)
        scale = np.max(np.abs(a))
        assert np.max(np.abs(a - b)) <= REL_TRAJECTORY * scale, series
    sp, sc = _metrics(results["python"].summary), _metrics(results["compiled"].summary)
    assert sp.keys() == sc.keys()
    for key, a in sp.items():
        b = sc[key]
        if isinstance(a, float) and isinstance(b, float):
            # absolute floor: metrics that are round-off at rest (V ~ 1e-13 J, errors ~1e-10)
            # 1e-12; the audit residuals and the energy mismatch are themselves ratios of
            # round-off-sized residuals (~1e-9) to the power flows, so the two backends'
            # different round-off moves them by ~1e-12 absolute: floor 1e-10 there.
            floor = 1e-10 if key.startswith(ROUND_OFF_METRICS) else 1e-12
            assert abs(a - b) <= REL_TRAJECTORY * max(abs(a), abs(b)) + floor, key
        else:
            assert a == b, key


def test_transition_fd_of_the_compiled_loop_equals_the_python_one() -> None:
    """mjd_transitionFD (implicitfast; it refuses RK4) of the closed loop: the plugin inside
    the step against the Python control callback. Same eps (1e-6): the round-off difference
    of tau (~1e-15) divided by eps bounds the difference, ~1e-9 of A's scale; 1e-7 allowed."""
    py, cc = _pair("pf_hold", "model.integrator=implicitfast")
    A = {}
    for setup in (py, cc):
        m, d = setup.scene.model, setup.data
        nx = 2 * m.nv + m.na
        A[setup.backend] = np.zeros((nx, nx))
        callback = setup.controller if setup.backend == "python" else None
        with control_callback(callback):
            mujoco.mjd_transitionFD(m, d, 1e-6, 1, A[setup.backend], None, None, None)
    scale = np.max(np.abs(A["python"]))
    assert np.max(np.abs(A["python"] - A["compiled"])) <= 1e-7 * scale
    # and the law is in it: without the law, A differs at the percent level
    m = py.scene.model
    A_open = np.zeros_like(A["python"])
    with control_callback(None):
        mujoco.mjd_transitionFD(m, py.data, 1e-6, 1, A_open, None, None, None)
    assert np.max(np.abs(A_open - A["compiled"])) > 1e-3 * scale


def test_rollout_two_threads_is_bit_identical_to_sequential_stepping() -> None:
    """mujoco.rollout over 3 initial states x 3 models with different gains (the plugin
    re-reads its config per model, though one MjData per thread steps them all), on 2
    threads: bit-identical (==) to mj_step in a Python loop."""
    setups = [
        setup_run(load_scenario("pp_hold", [f"controller.kp={kp}", "controller.backend=compiled"]))
        for kp in (500.0, 1000.0, 2000.0)
    ]
    models = [s.scene.model for s in setups]
    m0, d0 = models[0], setups[0].data
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    rng = np.random.default_rng(3)
    states = []
    for _ in range(3):
        d = mujoco.MjData(m0)
        mujoco.mj_copyData(d, m0, d0)
        d.qvel[:] = rng.normal(0, 0.3, m0.nv)
        s = np.zeros(mujoco.mj_stateSize(m0, spec))
        mujoco.mj_getState(m0, d, s, spec)
        states.append(s)
    x0 = np.array(states * 3)  # 9 rollouts: model i with every initial state
    ms = [m for m in models for _ in range(3)]
    nstep = 40
    datas = [mujoco.MjData(m0) for _ in range(2)]
    got, _ = rollout.rollout(ms, datas, x0, nstep=nstep)
    for i, (m, s) in enumerate(zip(ms, x0, strict=True)):
        d = mujoco.MjData(m)
        mujoco.mj_setState(m, d, s, spec)
        expected = np.zeros((nstep, s.size))
        for k in range(nstep):
            mujoco.mj_step(m, d)
            mujoco.mj_getState(m, d, expected[k], spec)
        np.testing.assert_array_equal(got[i], expected)
    # the gains matter: the three models' trajectories differ
    assert not np.array_equal(got[0], got[3]) and not np.array_equal(got[3], got[6])


def test_saturation_is_the_same_on_both_backends(tmp_path) -> None:
    """With torque limits at 5 % the clamp acts on law + gravity compensation alike."""
    results = {
        b: run(
            load_scenario(
                "pp_step",
                ["run.duration=0.2", "model.torque_limit_scale=0.05", f"controller.backend={b}",
                 "targets.steps=[{t = 0.05, offset = [0.0, 0.0, 0.05]}]"],
            ),
            out_dir=tmp_path / b,
        )
        for b in ("python", "compiled")
    }  # fmt: skip
    sat = {b: r.summary["saturated_steps"] for b, r in results.items()}
    assert sat["python"] == sat["compiled"] > 0
    np.testing.assert_array_equal(
        results["python"].monitor.saturated_joint, results["compiled"].monitor.saturated_joint
    )


def _model_with(config_edit: tuple[str, str]) -> str:
    _, cc = _pair("pp_hold")
    old, new = config_edit
    assert old in cc.scene.xml
    return cc.scene.xml.replace(old, new, 1)


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (('value="load/grasp"', 'value="load/nowhere"'), "unknown site 'load/nowhere'"),
        (('key="kp" value="1000.0 1000.0 1000.0"', 'key="kp" value="1000.0 1000.0"'),
         "config 'kp' must hold 3 numbers"),
        (('key="strategy" value="pp"', 'key="strategy" value="pq"'), "'pp' or 'pf'"),
        (('key="ks"', 'key="stiffness"'), "stiffness"),
    ],
)  # fmt: skip
def test_bad_plugin_config_is_a_clear_error(edit: tuple[str, str], message: str) -> None:
    """A bad <config> is a one-line ValueError from compiling, never a crash."""
    with pytest.raises(ValueError, match=message) as err:
        compile_model(_model_with(edit))
    assert "\n" not in str(err.value)


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (('value="0.0 1.0 2.0 3.5"', 'value="0.0 2.0 1.0 3.5"'), "'path_times' must be strictly"),
        (('value="0.0 1.0 2.0 3.5"', 'value="0.5 1.0 2.0 3.5"'), "starting at 0"),
        (('value="0.0 0.0 0.0 -0.35"', 'value="0.0 0.0 -0.35"'), "one per path time"),
        (('key="path_axis" value="0.0 0.0 1.0"', 'key="path_axis" value="0.0 0.0 2.0"'),
         "'path_axis' must be a unit vector"),
        (('key="path_centre"', 'key="path_center"'), "path_center"),
        (('value="0.0 0.0 1.0"', 'value=""'), "all or none"),
    ],
)  # fmt: skip
def test_bad_path_config_is_a_clear_error(edit: tuple[str, str], message: str) -> None:
    """A bad load-path <config> (law_path.h's inputs) is a one-line ValueError."""
    xml = setup_run(load_scenario("pp_transport", ["controller.backend=compiled"])).scene.xml
    old, new = edit
    assert old in xml
    with pytest.raises(ValueError, match=message) as err:
        compile_model(xml.replace(old, new, 1))
    assert "\n" not in str(err.value)


def test_missing_library_falls_back_and_compiled_is_refused(tmp_path, monkeypatch, capsys):
    """Loader pointed at a missing library: auto runs python with a one-line notice, and
    backend = "compiled" is a ScenarioError naming the field; the CLI exits 2, one line."""
    missing = tmp_path / "libnothing.so"
    monkeypatch.setenv(loader.ENV_OVERRIDE, str(missing))
    loader._forget_for_tests()
    try:
        setup = setup_run(load_scenario("pp_hold", ["run.duration=0.01"]))
        assert setup.backend == "python" and "not built" in setup.backend_reason
        notice = capsys.readouterr().err.strip().splitlines()
        assert len(notice) == 1 and "auto -> python" in notice[0] and str(missing) in notice[0]
        with pytest.raises(ScenarioError, match="unavailable") as err:
            setup_run(load_scenario("pp_hold", ["controller.backend=compiled"]))
        assert err.value.field == "controller.backend"
    finally:
        monkeypatch.delenv(loader.ENV_OVERRIDE)
        loader._forget_for_tests()
    out = tmp_path / "run"
    proc = subprocess.run(
        [sys.executable, "-m", "dualarm_sim.cli", "run", "pp_hold", "--out", str(out),
         "--set", "controller.backend=compiled", "--set", "run.duration=0.01"],
        env={**os.environ, loader.ENV_OVERRIDE: str(missing)},
        capture_output=True, text=True, check=False,
    )  # fmt: skip
    assert proc.returncode == 2, proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1 and "controller.backend" in proc.stderr
    assert not out.exists() or not any(out.iterdir())


@pytest.mark.parametrize("name", COMPILED)
def test_linearize_gives_the_same_verdict_on_both_backends(name: str) -> None:
    """`linearize` on each shipped scenario (a sampled one differentiates the period map of
    its own stepper, the plugin's digital controller on the compiled backend): same verdict;
    spectral radius to 1e-6 relative (the closed-loop Jacobians differ by the backends'
    round-off over the FD step, ~1e-9 relative; measured 3e-10 for realistic_sensor)."""
    lin = {
        b: linearize(name, [f"controller.backend={b}"], cross_check=False)
        for b in ("python", "compiled")
    }
    assert lin["python"].verdict == lin["compiled"].verdict
    assert [lin[b].info["backend"] for b in ("python", "compiled")] == ["python", "compiled"]
    if lin["compiled"].method == "sampled-augmented":
        # the compiled map's FD against the python reference's semi-analytic matrix
        # (measured 2e-10 sampled_delay, 3e-12 realistic_sensor; the FD's own error ~3e-10)
        check = linearize(name, ["controller.backend=compiled"]).cross_check
        assert check is not None and check < 1e-8
    rho_p, rho_c = lin["python"].spectral_radius, lin["compiled"].spectral_radius
    assert abs(rho_p - rho_c) <= 1e-6 * rho_p


def test_sampled_closed_loop_is_in_the_state(tmp_path) -> None:
    """Sampled mode with output delay, noise, filter and sensor delay: the digital controller
    (hold, queue, filter, FIFO, noise counter) is plugin state, so mj_getState halfway through
    and mj_setState into a fresh MjData continue the run bit for bit (==)."""
    setup = setup_run(
        load_scenario(
            "realistic_sensor",
            ["controller.backend=compiled", "controller.delay_ms=1.0", "run.duration=0.05"],
        )
    )
    m, d = setup.scene.model, setup.data
    assert setup.stepper.mode == "sampled" and setup.stepper.delay_steps == 4
    spec = mujoco.mjtState.mjSTATE_INTEGRATION
    state = np.zeros(mujoco.mj_stateSize(m, spec))
    for k in range(23):  # not a sample boundary (period 4 steps)
        setup.stepper.step(m, d, k)
    mujoco.mj_getState(m, d, state, spec)
    for k in range(23, 60):
        setup.stepper.step(m, d, k)
    other = mujoco.MjData(m)
    mujoco.mj_setState(m, other, state, spec)
    for k in range(23, 60):
        setup.stepper.step(m, other, k)
    np.testing.assert_array_equal(other.qpos, d.qpos)
    np.testing.assert_array_equal(other.plugin_state, d.plugin_state)
    # and the noise acts: without it the same 60 steps end elsewhere
    over = ["controller.backend=compiled", "controller.delay_ms=1.0"]
    quiet = setup_run(
        load_scenario(
            "realistic_sensor",
            [*over, "controller.sensor_noise_N=0", "controller.sensor_noise_Nm=0"],
        )
    )
    for k in range(60):
        quiet.stepper.step(quiet.scene.model, quiet.data, k)
    assert not np.array_equal(quiet.data.qpos, d.qpos)


def test_counter_based_noise_is_a_function_of_seed_and_sample() -> None:
    """controllers/noise.py (the numbers native/src/noise.h draws): sample n depends only on
    (seed, stream, n), in any order; 12000 samples x 6 are standard normal: mean within
    5 sigma (5/sqrt(72000) = 0.019), variance within 5 sigma (5 sqrt(2/72000) = 0.026)."""
    base = stream_base(7, 1)
    z = np.array([gaussian6(base, n) for n in range(12000)])
    np.testing.assert_array_equal(gaussian6(base, 4321), z[4321])
    assert not np.array_equal(gaussian6(stream_base(8, 1), 0), z[0])
    assert not np.array_equal(gaussian6(stream_base(7, 2), 0), z[0])
    assert abs(z.mean()) < 0.019 and abs(z.var() - 1) < 0.026
    # components uncorrelated (|r| < 5 / sqrt(12000) = 0.046)
    r = np.corrcoef(z.T) - np.eye(6)
    assert np.max(np.abs(r)) < 0.046


@pytest.mark.parametrize(
    ("integrator", "extra"),
    [
        ("Euler", ["controller.rate_hz=1000"]),  # every step, the split-step case
        ("implicitfast", ["controller.rate_hz=250", "controller.delay_ms=6"]),  # D = 1.5 P
        ("RK4", ["controller.rate_hz=500", "controller.delay_ms=1",
                 "controller.sensor_filter_hz=40", "controller.sensor_delay_ms=4",
                 "controller.sensor_noise_N=0.5", "controller.sensor_noise_Nm=0.02"]),
    ],
)  # fmt: skip
def test_sampled_digital_controller_matches_python(integrator: str, extra: list[str], tmp_path):
    """The compiled digital controller (hold, delay queue of D steps with D not a multiple of
    the period, filter, sensor FIFO, counter-based noise) against SampledStepper +
    SensorPipeline, PF (which uses the sensed wrench) on a force step: trajectories to
    REL_TRAJECTORY."""
    over = [
        f"model.integrator={integrator}", 'controller.mode="sampled"', "run.duration=0.2",
        "controller.force_steps=[{t = 0.05, force = 20.0}]", *extra,
    ]  # fmt: skip
    r = {
        b: run(load_scenario("pf_hold", [*over, f"controller.backend={b}"]), out_dir=tmp_path / b)
        for b in ("python", "compiled")
    }
    assert r["compiled"].summary["backend"] == "compiled"
    for series in ("qpos", "qvel", "tau"):
        a, b = getattr(r["python"].monitor, series), getattr(r["compiled"].monitor, series)
        assert np.max(np.abs(a - b)) <= REL_TRAJECTORY * np.max(np.abs(a)), series
    # the force step moved the loop (so the comparison is not of two resting states)
    assert np.ptp(r["compiled"].monitor.F_s[:, :3]) > 1.0


@pytest.mark.parametrize("name", ["pp_transport", "pf_transport"])
def test_sampled_controller_on_a_path_matches_python(name: str, tmp_path) -> None:
    """A digital controller (250 Hz, 6 ms output delay) on a moving load path: the plugin
    samples the path at the sample instants' time as SampledStepper does (data.time at the
    step that samples); trajectories and the sampled wrench to REL_TRAJECTORY, and the path
    moved the loop (the comparison is not of two resting states)."""
    over = [
        'controller.mode="sampled"', "controller.rate_hz=250", "controller.delay_ms=6",
        "run.duration=0.3", _PATH,
    ]  # fmt: skip
    r = {
        b: run(load_scenario(name, [*over, f"controller.backend={b}"]), out_dir=tmp_path / b)
        for b in ("python", "compiled")
    }
    assert r["compiled"].summary["backend"] == "compiled"
    for series in ("qpos", "qvel", "tau"):
        a, b = getattr(r["python"].monitor, series), getattr(r["compiled"].monitor, series)
        assert np.max(np.abs(a - b)) <= REL_TRAJECTORY * np.max(np.abs(a)), series
    moved = r["compiled"].monitor.p[-1] - r["compiled"].monitor.p[0]  # tool positions (n, 2, 3)
    assert np.max(np.abs(moved)) > 0.01  # [m] _PATH lifts 3 cm and carries 3 cm


def test_model_xml_alone_runs_the_closed_loop_in_a_fresh_process(tmp_path) -> None:
    """A compiled run's model.xml names the plugin and carries its whole configuration: a
    fresh process that loads the library (the precondition) and steps it from the home
    keyframe reproduces the run's first 50 steps bit for bit, with no dualarm code in the
    loop."""
    result = run(load_scenario("pp_hold", ["run.duration=0.05"]), out_dir=tmp_path / "run")
    assert result.setup.backend == "compiled"
    script = (
        "import sys, mujoco, numpy as np\n"
        "from dualarm_sim.native import load_plugin\n"
        "assert load_plugin().loaded\n"
        "m = mujoco.MjModel.from_xml_path(sys.argv[1])\n"
        "d = mujoco.MjData(m)\n"
        "mujoco.mj_resetDataKeyframe(m, d, m.key('home').id)\n"
        "d.qvel[:] = np.array(sys.argv[2].split(','), dtype=float)\n"
        "for _ in range(50):\n"
        "    mujoco.mj_step(m, d)\n"
        "print(','.join(repr(float(x)) for x in d.qpos))\n"
    )
    qvel0 = ",".join(repr(float(x)) for x in result.monitor.qvel[0])
    proc = subprocess.run(
        [sys.executable, "-c", script, str(tmp_path / "run" / "model.xml"), qvel0],
        capture_output=True, text=True, check=True,
    )  # fmt: skip
    qpos = np.array(proc.stdout.strip().split(","), dtype=float)
    np.testing.assert_array_equal(qpos, result.monitor.qpos[50])


def test_info_says_which_backend_and_why(tmp_path) -> None:
    """`dualarm info` names the backend a run would get and why: compiled with the library,
    python with the loader's reason when it is missing."""

    def info(*extra: str, env: dict[str, str] | None = None) -> str:
        proc = subprocess.run(
            [sys.executable, "-m", "dualarm_sim.cli", "info", *extra],
            capture_output=True, text=True, check=True, env=env,
        )  # fmt: skip
        (line,) = [x for x in proc.stdout.splitlines() if "controller backend" in x]
        return line

    assert "compiled (controller.backend = 'auto')" in info()
    assert 'python (controller.backend = "python")' in info("--set", "controller.backend=python")
    missing = str(tmp_path / "libnothing.so")
    line = info(env={**os.environ, loader.ENV_OVERRIDE: missing})
    assert "python (auto: compiled law library not built" in line and missing in line


def test_copying_data_does_not_leak_the_plugin_cache() -> None:
    """mj_copyData calls the plugin's copy callback, which once allocated a fresh ~40 KB
    config cache over the destination's own each time. 5000 copies would then grow the
    resident set by ~200 MB; the bound, 40 MB, leaves room for allocator noise."""

    def rss_mb() -> float:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20

    setup = setup_run(
        load_scenario("pf_hold", ["controller.mode=sampled", "controller.backend=compiled"])
    )
    model, src = setup.scene.model, setup.data
    dest = mujoco.MjData(model)
    mujoco.mj_copyData(dest, model, src)
    before = rss_mb()
    for _ in range(5000):
        mujoco.mj_copyData(dest, model, src)
    assert rss_mb() - before < 40.0
    mujoco.mj_step(model, dest)  # the copy still runs the closed loop
    assert np.all(np.isfinite(dest.qpos))
