"""Realism knobs (THEORY section 6): the sensor chain of a sampled controller (noise, filter,
delay; controllers/sensing.py), torque-limit scaling, and the existing gravity-model mismatch
and anisotropic force gains, each shown to do what it says. Scenario-level refusals of the new
fields are in tests/test_scenario.py.
"""

from __future__ import annotations

import dataclasses
import math
import tempfile
from pathlib import Path

import mujoco
import numpy as np
import pytest

from dualarm_sim.build import sensor_params, setup_run
from dualarm_sim.controllers.execution import SampledStepper, control_callback
from dualarm_sim.controllers.sensing import SensorParams, SensorPipeline
from dualarm_sim.runner import RunResult, run
from dualarm_sim.scenario import Scenario, load_scenario
from dualarm_sim.scene import SceneError, SceneParams

# The shipped realistic sensor with every part of the chain switched off.
QUIET = ["controller.sensor_noise_N=0", "controller.sensor_noise_Nm=0"]
BARE = [*QUIET, "controller.sensor_filter_hz=0", "controller.sensor_delay_ms=0"]


def run_in(tmp: Path, scenario: Scenario) -> RunResult:
    return run(scenario, out_dir=Path(tempfile.mkdtemp(dir=tmp)) / "run", keep_series=True)


def sampled_wrenches(scenario: Scenario, n_steps: int) -> tuple[np.ndarray, np.ndarray]:
    """Step `scenario` by hand; the true and sensed wrench (n_samples, 6) of every sample.

    On the python backend, whose SensorPipeline exposes them (tests/test_native.py ties the
    compiled sensor chain to it)."""
    controller = dataclasses.replace(scenario.controller, backend="python")
    setup = setup_run(dataclasses.replace(scenario, controller=controller))
    stepper, model, data = setup.stepper, setup.scene.model, setup.data
    assert isinstance(stepper, SampledStepper) and stepper.sensor is not None
    true, sensed = [], []
    with control_callback(None):
        for k in range(n_steps):
            setup.controller.set_time(k * model.opt.timestep)
            stepper.step(model, data, k)
            if k % stepper.period_steps == 0:
                true.append(stepper.sensor.last_true.copy())
                sensed.append(stepper.sensor.last_sensed.copy())
    return np.array(true), np.array(sensed)


# ------------------------------------------------------------------------ defaults untouched
def test_default_knobs_add_no_sensor_chain() -> None:
    for name in ("sampled_delay", "pf_hold"):
        s = load_scenario(name)
        c = s.controller
        assert (c.sensor_noise_N, c.sensor_noise_Nm, c.sensor_filter_hz) == (0.0, 0.0, 0.0)
        assert c.sensor_delay_ms == 0.0 and s.model.torque_limit_scale == 1.0
        sp = sensor_params(s)
        assert sp is None or not sp.active
        stepper = setup_run(s).stepper
        assert getattr(stepper, "sensor", None) is None  # the untouched code path
    sp = sensor_params(load_scenario("realistic_sensor"))
    assert sp is not None and sp.active
    assert (sp.period_s, sp.delay_samples, sp.delay_s) == (1e-3, 1, 1e-3)
    assert sp.alpha == pytest.approx(1 - math.exp(-2 * math.pi * 150 * 1e-3), rel=1e-15)


def test_law_sees_the_sensed_wrench() -> None:
    setup = setup_run(load_scenario("pf_hold", ["controller.force_desired=7.0"]))
    m, d, controller = setup.scene.model, setup.data, setup.controller
    d.qpos[setup.scene.follower.qpos_adr[0]] += 1e-3  # a non-zero true wrench
    mujoco.mj_fwdPosition(m, d)
    pipe = SensorPipeline(SensorParams(period_s=1e-3, noise_N=0.5, noise_Nm=0.01))
    out = controller.evaluate(m, d, sensor=pipe)
    ideal = controller.evaluate(m, d)
    assert np.array_equal(out.state.F_s, pipe.last_sensed)
    assert np.array_equal(ideal.state.F_s, pipe.last_true)
    assert not np.array_equal(out.state.F_s, ideal.state.F_s)
    F_d, kf = controller.setpoint.F_d, controller.gains.kf
    assert np.allclose(out.W[1], kf * (F_d + pipe.last_sensed), rtol=1e-14, atol=1e-12)
    assert np.array_equal(out.W[0], ideal.W[0])  # the leader's PD does not read the sensor


# ---------------------------------------------------------------------------------- noise
def test_noise_statistics_and_reset() -> None:
    sp = SensorParams(period_s=1e-3, noise_N=0.2, noise_Nm=0.005, seed=3)
    pipe = SensorPipeline(sp)
    F = np.array([1.0, -2.0, 3.0, 0.1, 0.2, -0.3])
    first = np.array([pipe(F) for _ in range(20000)]) - F
    assert np.allclose(first.mean(axis=0), 0.0, atol=4 * sp.std / math.sqrt(20000))
    assert np.allclose(first.std(axis=0), sp.std, rtol=0.03)
    pipe.reset()
    again = np.array([pipe(F) for _ in range(20000)]) - F
    assert np.array_equal(again, first)  # reset restarts the stream: deterministic
    other = SensorPipeline(SensorParams(period_s=1e-3, noise_N=0.2, noise_Nm=0.005, seed=4))
    assert not np.array_equal(other(F), F + first[0])


def test_noisy_runs_are_deterministic_per_seed(tmp_path: Path) -> None:
    sc = load_scenario("realistic_sensor", ["run.duration=0.2"])
    a, b = run_in(tmp_path, sc), run_in(tmp_path, sc)
    c = run_in(tmp_path, load_scenario("realistic_sensor", ["run.duration=0.2", "run.seed=1"]))
    n = a.summary["steps"] + 1
    assert np.array_equal(a.monitor.qpos[:n], b.monitor.qpos[:n])
    assert np.array_equal(a.monitor.tau[:n], b.monitor.tau[:n])
    assert a.summary["max_violation_W"] == b.summary["max_violation_W"]
    assert not np.array_equal(a.monitor.qpos[:n], c.monitor.qpos[:n])


# --------------------------------------------------------------------------------- filter
@pytest.mark.parametrize("delay", [0, 3])
def test_filter_step_response_is_the_first_order_response(delay: int) -> None:
    fc, T = 100.0, 1e-3
    pipe = SensorPipeline(SensorParams(period_s=T, filter_hz=fc, delay_samples=delay))
    out = [pipe(np.zeros(6))]  # sample 0 primes at rest; the step follows it
    out += [pipe(np.ones(6)) for _ in range(60)]
    y = np.array(out)
    n = np.arange(len(y))
    expected = np.where(n > delay, 1.0 - np.exp(-2 * math.pi * fc * (n - delay) * T), 0.0)
    assert np.allclose(y, expected[:, None], rtol=0, atol=1e-14)


def test_filter_in_the_loop_follows_its_recursion() -> None:
    sc = load_scenario("realistic_sensor", [*BARE, "controller.sensor_filter_hz=150"])
    true, sensed = sampled_wrenches(sc, 400)  # 100 samples at 1 kHz
    alpha = 1.0 - math.exp(-2 * math.pi * 150 * 1e-3)
    y = true[0].copy()  # primed at rest
    for x, z in zip(true, sensed, strict=True):
        y = y + alpha * (x - y)
        assert np.array_equal(z, y)
    assert np.max(np.abs(sensed - true)) > 1e-3  # the filter did something


def test_state_space_matches_the_pipeline() -> None:
    for fc, d in ((0.0, 0), (0.0, 2), (80.0, 0), (80.0, 4)):
        sp = SensorParams(period_s=2e-3, filter_hz=fc, delay_samples=d)
        A, B, C, D = sp.state_space()
        x = np.random.default_rng(0).standard_normal((50, 6))
        pipe = SensorPipeline(sp)
        got = np.array([pipe(row) for row in x])
        s = np.ones((A.shape[0], 6)) * x[0]  # primed with the first sample
        want = []
        for row in x:
            want.append(C @ s + D @ row[None])
            s = A @ s + B @ row[None]
        assert np.allclose(got, np.concatenate(want), rtol=0, atol=1e-13), (fc, d)


# ---------------------------------------------------------------------------------- delay
def test_sensor_delay_shifts_by_exactly_the_delay() -> None:
    sc = load_scenario("realistic_sensor", [*BARE, "controller.sensor_delay_ms=3"])
    true, sensed = sampled_wrenches(sc, 400)
    d = 3  # samples of 1 ms
    assert np.array_equal(sensed[d:], true[:-d])
    assert np.array_equal(sensed[:d], np.repeat(true[:1], d, axis=0))  # primed at rest
    assert np.max(np.abs(np.diff(true, axis=0))) > 1e-3  # the wrench moved


# ------------------------------------------------------------------------ the audit closes
@pytest.mark.parametrize("rate, delay_ms", [(1000.0, 1.0), (500.0, 2.0)])
def test_audit_closes_with_the_chain_active(tmp_path: Path, rate: float, delay_ms: float) -> None:
    sc = load_scenario(
        "realistic_sensor",
        [
            "run.duration=1.0",
            f"controller.rate_hz={rate}",
            f"controller.sensor_delay_ms={delay_ms}",
            "controller.delay_ms=1.0",  # an actuator delay on top
        ],
    )
    r = run_in(tmp_path, sc)
    s, f = r.summary, r.monitor.series().fields
    assert s["status"] == "completed"
    assert s["audit_residual_rel_rms"] < 1e-5
    assert s["verdict"] == "violated"  # noise injects power: the honest finding
    assert s["frac_steps_dVdt_positive"] > 0.01
    assert np.max(np.abs(f["P_sampling"])) > 1e-4  # where the chain's effect is booked


# --------------------------------------------------------------------------- torque limits
def test_torque_limit_scale_saturates_within_the_scaled_limits(tmp_path: Path) -> None:
    sc = load_scenario("pp_step", ["run.duration=1.3", "model.torque_limit_scale=0.3"])
    setup = setup_run(sc)
    limit = 0.3 * np.array([150.0] * 3 + [28.0] * 3)
    for arm in setup.scene.arms:
        assert np.allclose(arm.torque_limit, limit, rtol=1e-15)
    model, data = setup.scene.model, setup.data
    dofs = np.concatenate([a.dof_adr for a in setup.scene.arms])
    clamped = 0
    with control_callback(setup.controller):
        for k in range(setup.n_steps):
            setup.controller.set_time(k * model.opt.timestep)
            setup.stepper.step(model, data, k)
            applied = np.abs(data.qfrc_actuator[dofs])
            assert np.all(applied <= np.tile(limit, 2) * (1 + 1e-12))
            clamped += int(np.any(applied >= np.tile(limit, 2) * (1 - 1e-12)))
    assert clamped > 0
    r = run_in(tmp_path, sc)
    assert r.summary["saturated_steps"] > 0
    assert np.all(np.abs(r.monitor.tau) <= np.tile(limit, 2) * (1 + 1e-12))
    with pytest.raises(SceneError, match="torque_limit_scale"):
        SceneParams(torque_limit_scale=0.0)


# ------------------------------------------------------------- existing knobs, their effect
def test_gravity_model_mismatch_is_inconclusive(tmp_path: Path) -> None:
    sc = load_scenario("pp_hold", ["run.duration=1.0", "controller.load_mass_estimate=1.5"])
    s = run_in(tmp_path, sc).summary
    assert s["verdict"] == "inconclusive"
    assert s["audit_residual_rel_rms"] > s["audit_tolerance"]  # unmodelled gravity power


@pytest.mark.parametrize("kf", [(2.0, 0.5, 1.0), (0.5, 2.0, 1.0)])
def test_anisotropic_kf_steady_state_per_axis(tmp_path: Path, kf: tuple[float, ...]) -> None:
    sc = load_scenario("pf_hold", ["run.duration=3.0", f"controller.kf={list(kf)}"])
    r = run_in(tmp_path, sc)
    F_d = r.setup.controller.references.at(0.0).F_d[:3]  # -10 N along the load axis u = x
    assert np.allclose(F_d, [-10.0, 0.0, 0.0], atol=1e-4)
    k = np.asarray(kf)
    expected = -k / (1 + k) * F_d  # F_c = -F_s settles at kf_i/(1 + kf_i) F_d,i per axis
    assert np.allclose(r.summary["final_sensor_force_N"], expected, rtol=1e-3, atol=1e-2)
    assert r.summary["verdict"] != "certified"  # the certificate needs an isotropic kf
