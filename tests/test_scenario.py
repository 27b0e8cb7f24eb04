"""Scenario loading, defaults, TOML round trip, --set overrides and every refusal (no physics)."""

from __future__ import annotations

from pathlib import Path

import pytest

from dualarm_sim.paths import SCENARIOS_DIR
from dualarm_sim.scenario import (
    DEFAULT_SCENARIO,
    ControllerConfig,
    ForceStep,
    ModelConfig,
    Scenario,
    ScenarioError,
    TargetStep,
    list_scenarios,
    load_scenario,
    parse_override,
    scenario_from_dict,
    scenario_to_dict,
    scenario_to_toml,
)

SHIPPED = sorted(p.stem for p in SCENARIOS_DIR.glob("*.toml"))
EXPECTED = {
    "pp_hold",
    "pp_squeeze",
    "pp_step",
    "pf_hold",
    "pf_force_step",
    "pf_stiff_sensor",
    "sampled_delay",
    "realistic_sensor",
}


def refusal(raw: dict) -> ScenarioError:
    """The ScenarioError raised by validating the raw TOML-shaped dict `raw`."""
    with pytest.raises(ScenarioError) as info:
        scenario_from_dict("t", raw)
    return info.value


def write(tmp_path: Path, text: str, name: str = "case") -> Path:
    path = tmp_path / f"{name}.toml"
    path.write_text(text, encoding="utf-8")
    return path


# ------------------------------------------------------------------------------ shipped files
def test_shipped_set_and_default() -> None:
    assert EXPECTED <= set(SHIPPED)
    assert DEFAULT_SCENARIO in SHIPPED


@pytest.mark.parametrize("name", SHIPPED)
def test_every_shipped_file_loads_and_is_documented(name: str) -> None:
    s = load_scenario(name)
    assert s.name == name
    assert s.run.description and "\n" not in s.run.description
    text = (SCENARIOS_DIR / f"{name}.toml").read_text(encoding="utf-8")
    assert text.startswith("#")
    assert "dualarm_sim/scenario.py" in text and "README" in text


def test_shipped_values() -> None:
    hold = load_scenario("pp_hold")
    assert hold.controller.strategy == "pp" and hold.run.duration == 3.0
    assert hold.initial.leader_qvel == (0.1, -0.1, 0.1, 0.0, 0.0, 0.0)
    assert load_scenario("pp_squeeze").targets.squeeze == 0.01
    assert load_scenario("pp_step").targets.steps == (TargetStep(t=1.0, offset=(0, 0, 0.05)),)
    pf = load_scenario("pf_force_step").controller
    assert (pf.strategy, pf.force_desired, pf.force_steps) == ("pf", 10.0, (ForceStep(1.5, 20),))
    stiff = load_scenario("pf_stiff_sensor").model
    assert (stiff.ks, stiff.kr, stiff.timestep) == (1e6, 2000.0, 0.0002)
    sampled = load_scenario("sampled_delay")
    c = sampled.controller
    assert (c.mode, c.rate_hz, c.delay_ms) == ("sampled", 500.0, 2.0)
    assert (sampled.model.integrator, sampled.model.timestep) == ("RK4", 0.00025)
    real = load_scenario("realistic_sensor")
    c = real.controller
    assert (c.strategy, c.mode, c.rate_hz, real.model.timestep) == ("pf", "sampled", 1e3, 2.5e-4)
    assert (c.sensor_noise_N, c.sensor_noise_Nm) == (0.2, 0.005)
    assert (c.sensor_filter_hz, c.sensor_delay_ms) == (150.0, 1.0)


def test_list_scenarios_sorted_with_descriptions() -> None:
    listed = list_scenarios()
    assert [name for name, _ in listed] == SHIPPED
    assert all(desc for _, desc in listed)


def test_load_by_path(tmp_path: Path) -> None:
    path = write(tmp_path, "[model]\nks = 2e4\n", name="mine")
    for source in (path, str(path)):
        s = load_scenario(source)
        assert s.name == "mine" and s.model.ks == 2e4


# ----------------------------------------------------------------------------------- defaults
def test_defaults_from_empty_file(tmp_path: Path) -> None:
    s = load_scenario(write(tmp_path, ""))
    assert s == Scenario(name="case")
    assert s.run.duration == 3.0 and s.run.seed == 0 and s.run.description == ""
    m = s.model
    assert (m.ks, m.kr, m.load_mass, m.load_length, m.load_radius) == (1e4, 50.0, 2.0, 0.3, 0.02)
    assert (m.base_distance, m.integrator, m.timestep) == (None, "RK4", 0.001)  # None: by reach
    assert (m.leader_arm, m.follower_arm) == ("ur5e", "ur5e")
    assert (m.armature, m.joint_damping, m.gravity) == (0.1, 0.0, 9.81)
    c = s.controller
    assert (c.strategy, c.mode, c.rate_hz, c.delay_ms) == ("pp", "continuous", 1000.0, 0.0)
    assert c.kp == (1000.0,) * 3 and c.kv == (100.0,) * 3 and c.kf == (1.0,) * 3
    assert (c.kp_rot, c.kv_rot, c.force_desired, c.force_from_targets) == (50.0, 5.0, 10.0, False)
    assert c.force_steps == () and c.options == {} and c.load_mass_estimate is None
    assert (c.follower_kv, c.follower_kv_rot) == (0.0, 0.0)
    assert s.targets.squeeze == 0.0 and s.targets.steps == ()
    assert s.initial.leader_qvel == (0.0,) * 6 and s.initial.follower_qpos_offset == (0.0,) * 6
    assert s.testing.joint_power_injection == 0.0
    assert (s.record.mcap, s.record.rerun, s.record.tf_rate_hz) == (True, "save", 100.0)


def test_normalisation() -> None:
    s = scenario_from_dict("t", {"model": {"ks": 20000}, "controller": {"kp": [1, 2, 3]}})
    assert s.model.ks == 20000.0 and isinstance(s.model.ks, float)
    assert s.controller.kp == (1.0, 2.0, 3.0) and all(isinstance(k, float) for k in s.controller.kp)
    assert ControllerConfig(kv=7).kv == (7.0, 7.0, 7.0)


# --------------------------------------------------------------------------------- round trip
@pytest.mark.parametrize("name", SHIPPED)
def test_round_trip_through_toml(name: str, tmp_path: Path) -> None:
    s = load_scenario(name)
    assert load_scenario(write(tmp_path, scenario_to_toml(s), name=name)) == s


def test_round_trip_of_every_kind_of_value(tmp_path: Path) -> None:
    s = load_scenario(
        "pf_force_step",
        [
            "controller.kp=[100, 200.5, 300]",
            "controller.load_mass_estimate=1.5",
            "controller.options.filter={cutoff_hz = 50, kind = 'butter'}",
            "targets.steps=[{t = 0.5, offset = [0.01, 0, 0]}, {t = 2, offset = [0, 0, -0.02]}]",
            "run.description=round trip",
            "run.seed=7",
        ],
    )
    d = scenario_to_dict(s)
    assert d["controller"]["load_mass_estimate"] == 1.5
    again = load_scenario(write(tmp_path, scenario_to_toml(s), name=s.name))
    assert again == s


def test_resolved_toml_has_every_key_and_omits_unset_estimate() -> None:
    d = scenario_to_dict(load_scenario("pp_hold"))
    assert set(d) == {"run", "model", "controller", "targets", "initial", "testing", "record"}
    assert "load_mass_estimate" not in d["controller"]
    assert len(d["controller"]) == len(ControllerConfig.keys()) - 1
    # unset: by the arms' reach, and each arm class's own friction
    assert "base_distance" not in d["model"] and "joint_frictionloss" not in d["model"]
    assert len(d["model"]) == len(ModelConfig.keys()) - 2


# ---------------------------------------------------------------------------------- overrides
def test_parse_override_values() -> None:
    assert parse_override("model.ks=2e4") == (("model", "ks"), 2e4)
    assert parse_override("controller.kp=[100,200,300]") == (("controller", "kp"), [100, 200, 300])
    assert parse_override("model.integrator=Euler") == (("model", "integrator"), "Euler")
    assert parse_override(" record.mcap = false ") == (("record", "mcap"), False)
    assert parse_override('run.description="a = b"') == (("run", "description"), "a = b")
    assert parse_override("controller.options.a.b=1") == (("controller", "options", "a", "b"), 1)


def test_overrides_applied_before_validation() -> None:
    s = load_scenario(
        "pp_hold",
        [
            "model.ks=2e4",  # scalar
            "controller.kv=[10, 20, 30]",  # list
            "model.integrator=Euler",  # bare string
            "controller.options.gain.x=3",  # nested table created on the fly
            "initial.leader_qvel=[0, 0, 0, 0, 0, 0]",  # replaces the file's value
        ],
    )
    assert s.model.ks == 2e4 and s.controller.kv == (10.0, 20.0, 30.0)
    assert s.model.integrator == "Euler" and s.controller.options == {"gain": {"x": 3}}
    assert s.initial.leader_qvel == (0.0,) * 6
    with pytest.raises(ScenarioError) as info:
        load_scenario("pp_hold", ["model.ks=-1"])
    assert info.value.field == "model.ks"


def test_override_through_a_scalar_is_refused() -> None:
    with pytest.raises(ScenarioError, match=r"model\.ks is not a table"):
        load_scenario("pp_hold", ["model.ks=2e4", "model.ks.x=1"])
    err = refusal({"model": {"ks": {"x": 1}}})
    assert str(err) == "model.ks: must be a number > 0 [N/m], got {x = 1}"


# ----------------------------------------------------------------------------------- refusals
def test_refuses_unknown_key() -> None:
    err = refusal({"model": {"kss": 1.0}})
    assert err.field == "model.kss"
    assert str(err).startswith("unknown key model.kss (allowed keys in [model]: ks, kr, ")
    assert "did you mean ks?" in str(err)


def test_refuses_unknown_key_in_step() -> None:
    err = refusal({"targets": {"steps": [{"t": 1.0, "offset": [0, 0, 0], "dt": 1}]}})
    assert err.field == "targets.steps[0].dt" and "t, offset" in str(err)
    err = refusal({"controller": {"force_steps": [{"t": 1.0}]}})
    assert err.field == "controller.force_steps[0].force" and "missing key force" in str(err)


def test_refuses_unknown_table() -> None:
    err = refusal({"modle": {}})
    assert err.field == "modle"
    assert "unknown table [modle]" in str(err)
    assert "run, model, controller, targets, initial, testing, record" in str(err)


def test_refuses_wrong_type() -> None:
    err = refusal({"model": {"ks": "stiff"}})
    assert str(err) == 'model.ks: must be a number > 0 [N/m], got "stiff"'
    err = refusal({"model": "ks"})
    assert str(err) == 'model: must be a table, got "ks"'
    err = refusal({"initial": {"leader_qvel": [0, 0, 0]}})
    assert err.field == "initial.leader_qvel" and "list of 6 numbers" in str(err)
    err = refusal({"run": {"seed": 1.5}})
    assert str(err) == "run.seed: must be an integer >= 0, got 1.5"


def test_refuses_bool_as_number() -> None:
    err = refusal({"model": {"ks": True}})
    assert str(err) == "model.ks: must be a number > 0 [N/m], got true"
    err = refusal({"controller": {"kp": [1, True, 3]}})
    assert err.field == "controller.kp" and "list of 3 such numbers [N/m]" in str(err)
    assert refusal({"run": {"seed": False}}).field == "run.seed"
    assert refusal({"record": {"mcap": 1}}).field == "record.mcap"


def test_refuses_negative_stiffness() -> None:
    err = refusal({"model": {"ks": -5}})
    assert err.field == "model.ks"
    assert str(err) == "model.ks: must be a number > 0 [N/m], got -5"
    assert str(refusal({"model": {"kr": -1.0}})).startswith("model.kr: must be a number >= 0")
    with pytest.raises(ScenarioError, match=r"^ModelConfig|^model\.ks"):
        ModelConfig(ks=-5)


def test_refuses_non_positive_timestep() -> None:
    for dt in (0, -0.001, 0.02):
        err = refusal({"model": {"timestep": dt}})
        assert err.field == "model.timestep"
        assert str(err).startswith("model.timestep: must be a number in (0, 0.01] [s], got")


def test_refuses_non_finite_number() -> None:
    assert refusal({"model": {"ks": float("inf")}}).field == "model.ks"
    assert refusal({"controller": {"force_desired": float("nan")}}).field == (
        "controller.force_desired"
    )


def test_refuses_bad_integrator() -> None:
    err = refusal({"model": {"integrator": "rk4"}})
    assert str(err) == (
        'model.integrator: must be one of "Euler", "implicitfast", "RK4", got "rk4"'
    )


def test_refuses_bad_mode() -> None:
    err = refusal({"controller": {"mode": "fast"}})
    assert err.field == "controller.mode"
    assert str(err) == 'controller.mode: must be one of "continuous", "sampled", got "fast"'


def test_refuses_bad_strategy_name() -> None:
    for bad in ("", "p p", 3):
        err = refusal({"controller": {"strategy": bad}})
        assert err.field == "controller.strategy" and "identifier" in str(err)


def test_refuses_rate_not_multiple_of_timestep() -> None:
    err = refusal({"controller": {"mode": "sampled", "rate_hz": 300.0}})
    assert err.field == "controller.rate_hz"
    assert "integer multiple of model.timestep" in str(err) and "300" in str(err)
    err = refusal({"controller": {"mode": "sampled", "rate_hz": 2000.0}})
    assert err.field == "controller.rate_hz" and "1/model.timestep" in str(err)
    err = refusal({"controller": {"mode": "sampled", "delay_ms": 1.5}})
    assert err.field == "controller.delay_ms" and "integer multiple of model.timestep" in str(err)
    # A 0.2 ms step divides 1 ms (5 steps) within the relative tolerance.
    ok = {"mode": "sampled", "rate_hz": 1000.0, "delay_ms": 0.6}
    scenario_from_dict("t", {"model": {"timestep": 0.0002}, "controller": ok})


def test_refuses_delay_in_continuous_mode() -> None:
    err = refusal({"controller": {"delay_ms": 2.0}})
    assert err.field == "controller.delay_ms" and '"sampled"' in str(err)


SENSOR_KEYS = ("sensor_noise_N", "sensor_noise_Nm", "sensor_filter_hz", "sensor_delay_ms")


@pytest.mark.parametrize("key", SENSOR_KEYS)
def test_refuses_sensor_chain_in_continuous_mode(key: str) -> None:
    err = refusal({"controller": {key: 1.0}})
    assert err.field == f"controller.{key}"
    assert str(err).startswith(f'controller.{key}: needs controller.mode = "sampled"')
    assert "\n" not in str(err) and str(err).endswith("got 1.0")


@pytest.mark.parametrize("key", SENSOR_KEYS)
def test_refuses_negative_sensor_values(key: str) -> None:
    err = refusal({"controller": {"mode": "sampled", key: -0.1}})
    assert err.field == f"controller.{key}"
    assert str(err).startswith(f"controller.{key}: must be a number >= 0 [")


def test_refuses_sensor_filter_at_or_above_nyquist() -> None:
    for fc in (500.0, 800.0):
        err = refusal({"controller": {"mode": "sampled", "sensor_filter_hz": fc}})
        assert err.field == "controller.sensor_filter_hz"
        assert str(err) == (
            "controller.sensor_filter_hz: must be 0 (off) or below controller.rate_hz/2 = 500 "
            f"[Hz] (Nyquist), got {fc!r}"
        )
    ok = {"mode": "sampled", "sensor_filter_hz": 499.0}
    assert scenario_from_dict("t", {"controller": ok}).controller.sensor_filter_hz == 499.0


def test_refuses_sensor_delay_not_a_multiple_of_the_control_period() -> None:
    timing = {"model": {"timestep": 0.00025}}
    for delay in (0.5, 1.25):
        c = {"mode": "sampled", "rate_hz": 1000.0, "sensor_delay_ms": delay}
        err = refusal({**timing, "controller": c})
        assert err.field == "controller.sensor_delay_ms"
        assert str(err) == (
            "controller.sensor_delay_ms: must be an integer multiple of the control period "
            f"1/controller.rate_hz (1 ms), got {delay!r}"
        )
    c = {"mode": "sampled", "rate_hz": 500.0, "sensor_delay_ms": 6.0}  # 3 periods of 2 ms
    assert scenario_from_dict("t", {**timing, "controller": c}).controller.sensor_delay_ms == 6.0


def test_refuses_torque_limit_scale_out_of_range() -> None:
    for scale in (0, -0.5, 1.5):
        err = refusal({"model": {"torque_limit_scale": scale}})
        assert err.field == "model.torque_limit_scale"
        assert str(err).startswith("model.torque_limit_scale: must be a number in (0, 1] [-]")
    assert scenario_from_dict("t", {"model": {"torque_limit_scale": 0.2}}).model == ModelConfig(
        torque_limit_scale=0.2
    )


def test_refuses_step_time_beyond_duration() -> None:
    err = refusal({"run": {"duration": 2.0}, "targets": {"steps": [{"t": 2.5, "offset": [0] * 3}]}})
    assert err.field == "targets.steps[0].t"
    assert str(err) == "targets.steps[0].t: must be < run.duration = 2 [s], got 2.5"
    force = {"force_steps": [{"t": 1.0, "force": 5.0}, {"t": 3.0, "force": 1.0}]}
    assert refusal({"controller": force}).field == "controller.force_steps[1].t"


def test_refuses_unordered_or_out_of_range_steps() -> None:
    steps = [{"t": 1.0, "offset": [0, 0, 0]}, {"t": 1.0, "offset": [0, 0, 0.01]}]
    err = refusal({"targets": {"steps": steps}})
    assert err.field == "targets.steps[1].t" and "strictly increasing" in str(err)
    err = refusal({"targets": {"steps": [{"t": 1.0, "offset": [0.3, 0.3, 0]}]}})
    assert err.field == "targets.steps[0].offset" and "norm <= 0.3 [m]" in str(err)
    assert refusal({"targets": {"steps": [{"t": 0.0, "offset": [0] * 3}]}}).field == (
        "targets.steps[0].t"
    )
    assert refusal({"targets": {"squeeze": 0.1}}).field == "targets.squeeze"


def test_refuses_malformed_override() -> None:
    for text in ("model.ks", "=3", "ks=3", "model..ks=1", ".ks=1"):
        with pytest.raises(ScenarioError) as info:
            parse_override(text)
        assert info.value.field == "--set"
        assert f'"{text}"' in str(info.value) and "table.key=value" in str(info.value)


def test_toml_syntax_error_names_file_and_line(tmp_path: Path) -> None:
    path = write(tmp_path, "[model]\nks = 1e4\nkr = = 3\n")
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    assert str(path) in str(info.value) and "line 3" in str(info.value)


def test_unknown_scenario_name_lists_available() -> None:
    with pytest.raises(ScenarioError) as info:
        load_scenario("pp_hodl")
    assert 'unknown scenario "pp_hodl"' in str(info.value)
    assert all(name in str(info.value) for name in SHIPPED)
    with pytest.raises(ScenarioError, match="not found"):
        load_scenario("no/such/file.toml")


def test_resolved_scenario_keeps_its_name_under_another_file_name(tmp_path: Path) -> None:
    """A run directory's scenario.toml carries run.name, so it runs under the original name."""
    s = load_scenario("pp_squeeze", ["controller.kp=1500"])
    copy = tmp_path / "scenario.toml"
    copy.write_text(scenario_to_toml(s))
    again = load_scenario(copy)
    assert again == s and again.name == "pp_squeeze" == again.run.name
