"""The runner: shipped scenarios end to end, determinism, refusals before anything is written,
divergence, interruption, and the run directory's files (physics runs, shortened)."""

from __future__ import annotations

import dataclasses
import json
from importlib.metadata import entry_points
from pathlib import Path

import mujoco
import numpy as np
import pytest

from dualarm_sim import paths
from dualarm_sim.build import initial_data, scene_params, setup_run
from dualarm_sim.controllers import ENTRY_POINT_GROUP
from dualarm_sim.opspace import SIGMA_MIN_SINGULAR
from dualarm_sim.runner import RUN_FILES, RunResult, run
from dualarm_sim.scenario import Scenario, ScenarioError, list_scenarios, load_scenario
from dualarm_sim.scene import build_scene
from dualarm_sim.sinks import model_binary

SHIPPED = [name for name, _ in list_scenarios()]
REGISTERED = sorted(ep.name for ep in entry_points(group=ENTRY_POINT_GROUP))
# Shortened versions of the shipped scenarios: 0.5 s, with their events moved inside it.
SHORT: dict[str, tuple[str, ...]] = {
    "pf_force_step": ("controller.force_steps=[{t = 0.25, force = 20.0}]",),
    "pp_step": ("targets.steps=[{t = 0.25, offset = [0.0, 0.0, 0.05]}]",),
    "pf_stiff_sensor": ("run.duration=0.1",),  # 0.2 ms steps: 500 of them
}
# A combination of joint offsets within the allowed |0.5| rad that puts a UR5e arm at a
# shoulder-type singularity (sigma_min(J) = 3.3e-4; found by a grid search over the corners
# of the allowed box). Home wrist_2 (1.0094 rad) is out of reach of the limits.
SINGULAR_OFFSET = "[0.0, -0.5, 0.5, 0.5, -0.5, 0.0]"


def short(name: str, *extra: str) -> Scenario:
    return load_scenario(name, ["run.duration=0.5", *SHORT.get(name, ()), *extra])


def summary_without_wall_time(run_dir: Path) -> str:
    summary = json.loads((run_dir / "summary.json").read_text())
    del summary["wall_time_s"]
    return json.dumps(summary, sort_keys=True)  # float repr round-trips: text equality is exact


def series_bytes(result: RunResult) -> dict[str, bytes]:
    s = result.monitor.series()
    out = {f"fields.{k}": v.tobytes() for k, v in s.fields.items()}
    for name in ("t", "audited", "speed", "p_tool", "saturated"):
        out[name] = np.asarray(getattr(s, name)).tobytes()
    return out


# ---------------------------------------------------------------------- shipped scenarios
def test_short_overrides_name_shipped_scenarios() -> None:
    assert set(SHORT) <= set(SHIPPED) and len(SHIPPED) >= 7


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_scenario_runs_to_its_end_deterministically(name: str, tmp_path: Path) -> None:
    """Two runs of the same scenario in one process give the same numbers: summary.json
    (all but the wall time) textually equal, every monitor series bit for bit."""
    s = short(name)
    a = run(s, out_dir=tmp_path / "a", keep_series=True)
    b = run(s, out_dir=tmp_path / "b", keep_series=True)
    n = round(s.run.duration / s.model.timestep)
    for r in (a, b):
        assert r.summary["status"] == "completed", r.summary["divergence_reason"]
        assert r.summary["steps"] == n and r.summary["verdict"] != "diverged"
        assert r.summary["sim_time_s"] == pytest.approx(s.run.duration, rel=1e-12)
        assert len(r.monitor.series().t) == n + 1
    assert summary_without_wall_time(a.run_dir) == summary_without_wall_time(b.run_dir)
    assert series_bytes(a) == series_bytes(b)
    assert a.setup.data.qpos.tobytes() == b.setup.data.qpos.tobytes()


# ----------------------------------------------------------------------------- refusals
def refused(s: Scenario, tmp_path: Path) -> ScenarioError:
    """The ScenarioError `run` raises for `s`, after checking nothing was written."""
    out = tmp_path / "run"
    with pytest.raises(ScenarioError) as info:
        run(s, out_dir=out)
    assert not out.exists()
    assert "\n" not in str(info.value)
    return info.value


@pytest.mark.parametrize(
    ("offset", "arm", "where"),
    [
        ("[0.3, 0.0, 0.0]", "follower", "[0.95, 0.0, 0.4]"),
        ("[-0.3, 0.0, 0.0]", "leader", "[0.05, 0.0, 0.4]"),
    ],
)
def test_unreachable_target_is_refused(tmp_path: Path, offset: str, arm: str, where: str) -> None:
    s = short("pp_hold", f"targets.steps=[{{t = 0.25, offset = {offset}}}]")
    err = refused(s, tmp_path)
    assert err.field == "targets.steps"
    assert str(err) == (
        f"targets.steps: the {arm} target at t = 0.25 s, p = {where} m, cannot be reached"
    )


def test_reachable_target_step_is_accepted() -> None:
    """The same size of step upwards is reachable: the check is not a blanket size limit."""
    setup = setup_run(short("pp_hold", "targets.steps=[{t = 0.25, offset = [0.0, 0.0, 0.3]}]"))
    assert len(setup.controller.references.setpoints) == 2


@pytest.mark.parametrize("arm", ["leader", "follower"])
def test_singular_start_is_refused(tmp_path: Path, arm: str) -> None:
    s = short("pp_hold", f"initial.{arm}_qpos_offset={SINGULAR_OFFSET}")
    err = refused(s, tmp_path)
    assert err.field == f"initial.{arm}_qpos_offset"
    assert str(err).startswith(
        f"initial.{arm}_qpos_offset: the start is singular for the {arm} "
        "(smallest singular value of J "
    )
    sigma = float(str(err).split("of J ")[1].split(" <")[0])
    assert sigma < SIGMA_MIN_SINGULAR


def test_initial_data_guard_uses_the_smallest_singular_value() -> None:
    """build.initial_data directly: the singular offsets are refused, half of them are not
    (sigma_min stays well above the 1e-2 threshold), home itself is fine."""
    s = load_scenario("pp_hold", [f"initial.leader_qpos_offset={SINGULAR_OFFSET}"])
    scene = build_scene(scene_params(s))
    with pytest.raises(ScenarioError, match="singular for the leader"):
        initial_data(s, scene)
    half = load_scenario(
        "pp_hold", ["initial.leader_qpos_offset=[0.0, -0.25, 0.25, 0.25, -0.25, 0.0]"]
    )
    data = initial_data(half, scene)
    expected = scene.q_home[scene.leader.qpos_adr] + np.array([0, -0.25, 0.25, 0.25, -0.25, 0])
    np.testing.assert_array_equal(data.qpos[scene.leader.qpos_adr], expected)
    np.testing.assert_array_equal(data.qvel[scene.leader.dof_adr], s.initial.leader_qvel)


def test_unknown_strategy_is_refused(tmp_path: Path) -> None:
    err = refused(short("pp_hold", 'controller.strategy="ppp"'), tmp_path)
    assert err.field == "controller.strategy"
    assert {"pf", "pp"} <= set(REGISTERED)
    assert str(err) == (
        f"controller.strategy: unknown controller 'ppp'; registered: {', '.join(REGISTERED)}"
    )


def test_a_directory_holding_a_run_is_not_reused(tmp_path: Path) -> None:
    """A second run into the same directory would mix two runs' files: refused up front,
    and the first run's files are left untouched."""
    s = short("pp_hold", "run.duration=0.05")
    out = tmp_path / "run"
    run(s, out_dir=out)
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    with pytest.raises(ScenarioError) as info:
        run(short("pp_hold", "run.duration=0.1"), out_dir=out)
    assert info.value.field == "--out"
    assert str(info.value) == (
        f"--out {out}: already holds a run (summary.json, scenario.toml, model.xml); "
        "choose a new directory"
    )
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    empty = tmp_path / "empty"
    empty.mkdir()
    assert run(s, out_dir=empty).summary["status"] == "completed"  # an empty one is fine


def test_default_run_directory_is_under_logs(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setenv(paths.LOGS_ENV, str(tmp_path / "logs"))
    a = run(short("pp_hold", "run.duration=0.02"))
    b = run(short("pp_hold", "run.duration=0.02"))
    assert a.run_dir.parent == b.run_dir.parent == tmp_path / "logs" / "pp_hold"
    assert a.run_dir != b.run_dir  # two runs in the same second do not collide
    assert all((r.run_dir / "summary.json").is_file() for r in (a, b))


# ---------------------------------------------------------------- divergence, interruption
def check_files(run_dir: Path, status: str) -> dict:
    for name in ("summary.json", "scenario.toml", "model.xml"):
        assert (run_dir / name).is_file(), name
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["status"] == status
    return summary


@pytest.mark.parametrize(
    "overrides",
    [
        pytest.param(("testing.joint_power_injection=50",), id="power-injection"),
        pytest.param(("model.ks=1e7", 'model.integrator="Euler"'), id="stiff-sensor-euler"),
    ],
)
def test_destabilised_run_ends_diverged_with_every_file(tmp_path: Path, overrides) -> None:
    s = short("pp_hold", "run.duration=1.0", *overrides)
    r = run(s, out_dir=tmp_path)
    summary = check_files(tmp_path, "diverged")
    assert summary == json.loads(json.dumps(r.summary))
    assert summary["verdict"] == "diverged"
    assert 0 < summary["diverged_at_s"] < 1.0
    assert summary["diverged_at_s"] == pytest.approx(summary["steps"] * s.model.timestep)
    assert summary["steps"] < r.setup.n_steps
    assert summary["divergence_reason"].startswith("runaway joint speed")
    assert dataclasses.replace(load_scenario(tmp_path / "scenario.toml"), name=s.name) == s


def test_interrupted_run_writes_every_file(tmp_path: Path) -> None:
    """Ctrl-C mid-run (KeyboardInterrupt from the progress callback, which runs between steps)
    ends the run with status "interrupted" after the steps done so far."""
    seen: list[int] = []

    def progress(step: int, total: int) -> None:
        seen.append(step)
        if seen == [100, 200]:  # once: a second Ctrl-C would abort the test session
            raise KeyboardInterrupt

    s = short("pp_hold")  # continuous: the control callback is installed while it runs
    r = run(s, out_dir=tmp_path, progress=progress, keep_series=True)
    summary = check_files(tmp_path, "interrupted")
    assert seen == [100, 200, 200]  # the final report after the interrupt
    assert summary["steps"] == 200 and summary["sim_time_s"] == pytest.approx(0.2)
    assert summary["diverged_at_s"] is None and summary["verdict"] != "diverged"
    assert len(r.monitor.series().t) == 201
    assert mujoco.get_mjcb_control() is None  # the callback was removed on the way out


# ------------------------------------------------------------------ the run's own files
def test_resolved_scenario_and_model_reproduce_the_run(tmp_path: Path) -> None:
    """scenario.toml loads back to the same Scenario (its name is the file stem, so it comes
    back as "scenario"); model.xml compiles to the model that ran, bit for bit (MJB bytes)."""
    s = load_scenario(
        "pf_force_step",
        [
            "run.duration=0.1",
            "controller.force_steps=[{t = 0.05, force = 20.0}]",
            "controller.load_mass_estimate=1.5",
            "controller.kp=[900.0, 1000.0, 1100.0]",
            'controller.options={note = "for a plugin"}',
            "model.ks=12345.678",
        ],
    )
    r = run(s, out_dir=tmp_path)
    back = load_scenario(tmp_path / "scenario.toml")
    assert dataclasses.replace(back, name=s.name) == s
    xml = (tmp_path / "model.xml").read_text()
    assert xml == r.setup.scene.xml
    model = r.setup.scene.model
    again = mujoco.MjModel.from_xml_string(xml)
    differ = [
        name
        for name in dir(model)
        if not name.startswith("_")
        and isinstance(getattr(model, name, None), np.ndarray)
        and getattr(model, name).tobytes() != getattr(again, name).tobytes()
    ]
    assert differ == [], f"model.xml compiles to a different model in: {differ}"
    assert model_binary(again) == model_binary(model)


def test_summary_records_versions_and_layout(tmp_path: Path) -> None:
    import dualarm_sim

    r = run(short("pp_hold", "run.duration=0.05"), out_dir=tmp_path)
    assert set(RUN_FILES) >= {p.name for p in tmp_path.iterdir()}
    assert r.summary["mujoco_version"] == mujoco.__version__
    assert r.summary["dualarm_sim_version"] == dualarm_sim.__version__
    assert len(r.summary["final_sensor_force_N"]) == 3
    assert len(r.summary["final_sensor_torque_Nm"]) == 3
    assert set(r.summary["final_position_error_m"]) == {"leader", "follower"}
