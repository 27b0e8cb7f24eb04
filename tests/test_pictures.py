"""The pictures: report.png, the Rerun blueprint, stability maps. Structure, not pixels.

Short real runs (0.3 s or less) are shared per module: a PF force step and a PP setpoint step
inside the run (both certified), and the realistic sensor (violated within 5 ms).
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
from matplotlib.figure import Figure

from dualarm_sim.recording.mcap_read import read_run
from dualarm_sim.recording.report import (
    AUDITED_TITLE,
    IN_HOLD_LABEL,
    draw_report,
    load_summary,
    make_report,
    relative_residual,
)
from dualarm_sim.runner import run
from dualarm_sim.scenario import load_scenario
from dualarm_sim.sinks import make_recorder

UNIT = re.compile(r"\[[^\]]+\]")  # a unit in brackets: [W], [N m], [-]


def _record(root: Path, name: str, *overrides: str) -> Path:
    out = root / name
    run(
        load_scenario(name, list(overrides)),
        out_dir=out,
        sinks=lambda setup, d: make_recorder(setup, d, rerun="off"),
    )
    return out


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("pictures")
    return {
        "pf": _record(
            root,
            "pf_force_step",
            "run.duration=0.3",
            "controller.force_steps=[{t=0.15,force=20.0}]",
        ),
        "pp": _record(
            root, "pp_step", "run.duration=0.3", "targets.steps=[{t=0.1,offset=[0.0,0.0,0.01]}]"
        ),
        "violated": _record(root, "realistic_sensor", "run.duration=0.05"),
    }


def _figure(run_dir: Path) -> Figure:
    return draw_report(read_run(run_dir / "run.mcap"), load_summary(run_dir / "run.mcap"))


def _texts(fig: Figure) -> list[str]:
    out = [t.get_text() for t in fig.texts]
    for sub in fig.subfigs:
        out += [t.get_text() for t in sub.texts]
        if sub._suptitle is not None:
            out.append(sub._suptitle.get_text())
    return out


def _axes(fig: Figure) -> list:
    return [ax for ax in fig.get_axes() if ax.get_visible()]


@pytest.mark.parametrize("key", ["pf", "pp", "violated"])
def test_report_header_carries_the_verdict_and_the_step_count(runs, key) -> None:
    """The header says the summary's verdict (in its colour), n/a for fields the summary lacks,
    and summary.json's step count (not the MCAP's rows, one more: the initial state)."""
    summary = json.loads((runs[key] / "summary.json").read_text())
    fig = _figure(runs[key])
    texts = _texts(fig)
    verdict_line = next(t for t in texts if t.startswith("verdict:"))
    assert f"verdict: {summary['verdict']}" in verdict_line
    expected = "n/a" if "stability" not in summary else str(summary["stability"])
    assert f"stability: {expected}" in verdict_line
    assert any(f"{summary['steps']} physics steps" in t for t in texts)
    assert read_run(runs[key] / "run.mcap").n_steps == summary["steps"] + 1
    assert any("audit residual" in t and "tolerance" in t for t in texts)
    assert summary["verdict"] == ("violated" if key == "violated" else "certified")


def test_report_header_without_a_summary_says_na(runs) -> None:
    """A killed run has no summary.json: the header says so rather than invent a verdict."""
    fig = draw_report(read_run(runs["pp"] / "run.mcap"), None)
    assert any("verdict: n/a" in t for t in _texts(fig))
    assert any("300 physics steps" in t for t in _texts(fig))  # rows - 1


def test_every_report_axis_has_a_title_and_labels_with_units(runs) -> None:
    fig = _figure(runs["pf"])
    axes = _axes(fig)
    assert len(axes) >= 7  # six panels + the pose panel's right-hand axis
    for ax in axes:
        assert UNIT.search(ax.get_ylabel()), f"no unit on y label {ax.get_ylabel()!r}"
    main = [ax for ax in axes if ax.get_title(loc="left")]
    assert len(main) == 6
    assert main[-1].get_xlabel() == "simulation time [s]"


def test_report_residual_panel_holds_the_audited_samples_only(runs) -> None:
    """The residual panel's points are exactly |residual| / rms(scale) at audited steps."""
    rec = read_run(runs["pp"] / "run.mcap")
    audited = rec.field("/monitor", "audited") > 0.5
    assert 0 < audited.sum() < rec.n_steps  # the setpoint jump's samples are excluded
    fig = draw_report(rec, load_summary(runs["pp"] / "run.mcap"))
    ax = next(a for a in _axes(fig) if a.get_title(loc="left").startswith(AUDITED_TITLE))
    points = next(line for line in ax.get_lines() if line.get_linestyle() == "None")
    t_a, rel, ref = relative_residual(rec)
    np.testing.assert_array_equal(points.get_xdata(), rec.t_ns[audited] * 1e-9)
    np.testing.assert_array_equal(points.get_xdata(), t_a)
    np.testing.assert_array_equal(points.get_ydata(), rel)
    scale = sum(np.abs(rec.field("/monitor", n)) for n in ("dVdt_predicted", "P_known", "dKdt"))[
        audited
    ]
    # Same formula, same float64 operations in another order: equal to 1e-12 relative.
    np.testing.assert_allclose(
        points.get_ydata(),
        np.abs(rec.field("/monitor", "residual")[audited]) / np.sqrt(np.mean(scale**2)),
        rtol=1e-12,
    )
    assert ref == pytest.approx(np.sqrt(np.mean(scale**2)), rel=1e-12)
    assert ax.get_yscale() == "log"
    tolerance = json.loads((runs["pp"] / "summary.json").read_text())["audit_tolerance"]
    assert any(np.all(line.get_ydata() == tolerance) for line in ax.get_lines())


def test_report_draws_every_booked_term_the_desired_and_steady_force_and_the_markers(
    runs,
) -> None:
    fig = _figure(runs["violated"])
    axes = {ax.get_title(loc="left"): ax for ax in _axes(fig) if ax.get_title(loc="left")}
    power = next(ax for title, ax in axes.items() if title.startswith("dV/dt"))
    labels = [line.get_label() for line in power.get_lines()]
    assert "P_sampling" in labels and "dV/dt measured" in labels
    assert any(label.startswith("zero throughout:") for label in labels)
    force = next(ax for title, ax in axes.items() if title.startswith("sensed force"))
    labels = [line.get_label() for line in force.get_lines()]
    assert {"F_s x", "F_s y", "F_s z", "F_d desired", "F* = kf/(1+kf) F_d"} <= set(labels)
    F_star = next(line for line in force.get_lines() if line.get_label().startswith("F*"))
    np.testing.assert_allclose(F_star.get_ydata(), 5.0)  # kf = 1, F_d = 10 N: exact
    summary = json.loads((runs["violated"] / "summary.json").read_text())
    # a sampled run: the verdict judges V per control period (THEORY 8); the first in-hold
    # rise of dV/dt is drawn apart, as reported but not judged
    first = [line for line in power.get_lines() if line.get_label() == "first violation"]
    assert first == [] or first[0].get_xdata()[0] == summary["discrete_first_increase_s"]
    V_ax = next(ax for title, ax in axes.items() if title.startswith("Lyapunov"))
    marker = next(line for line in V_ax.get_lines() if line.get_label() == "first violation")
    assert marker.get_xdata()[0] == summary["discrete_first_increase_s"]
    in_hold = next(line for line in V_ax.get_lines() if line.get_label() == IN_HOLD_LABEL)
    assert in_hold.get_xdata()[0] == summary["first_violation_s"]

    pf = _figure(runs["pf"])
    V_ax = next(ax for ax in _axes(pf) if ax.get_title(loc="left").startswith("Lyapunov"))
    by_label = {line.get_label(): line for line in V_ax.get_lines()}
    assert by_label["F_d step"].get_xdata()[0] == 0.15
    assert by_label["setpoint jump"].get_xdata()[0] == pytest.approx(0.15, abs=1e-3)
    V = read_run(runs["pf"] / "run.mcap").field("/monitor", "V")
    relative = next(line for label, line in by_label.items() if label.startswith("V - V_end"))
    np.testing.assert_array_equal(relative.get_ydata(), V - V[-1])  # relative, not redefined


def test_make_report_writes_the_png(runs, tmp_path) -> None:
    png = make_report(runs["pf"] / "run.mcap", tmp_path / "r.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000


def test_one_step_count_everywhere(runs) -> None:
    """summary.json, the MCAP close record and the report title give the same step count."""
    from mcap.reader import make_reader

    summary = json.loads((runs["pf"] / "summary.json").read_text())
    with open(runs["pf"] / "run.mcap", "rb") as f:
        meta = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
    assert int(meta["dualarm_close"]["n_steps"]) == summary["steps"] == 300
    assert int(meta["dualarm_close"]["n_rows"]) == read_run(runs["pf"] / "run.mcap").n_steps == 301
    assert any("300 physics steps" in t for t in _texts(_figure(runs["pf"])))


# -- Rerun layout ----------------------------------------------------------------------------


def _blueprint_views(container) -> list:
    """Every view under a blueprint container, depth first."""
    import rerun.blueprint as rrb

    out = []
    for item in container.contents:
        out += [item] if isinstance(item, rrb.View) else _blueprint_views(item)
    return out


@pytest.fixture(scope="module")
def pf_header(runs):
    return read_run(runs["violated"] / "run.mcap").header


def test_blueprint_has_tabs_of_named_views_with_units(pf_header) -> None:
    import rerun.blueprint as rrb

    from dualarm_sim.recording.rerun_blueprint import PLOT_TABS, SCENE_VIEW, build_blueprint

    root = build_blueprint(pf_header).root_container
    scene, tabs = root.contents
    assert isinstance(scene, rrb.Spatial3DView) and scene.name == SCENE_VIEW
    assert isinstance(tabs, rrb.Tabs)
    assert [t.name for t in tabs.contents] == ["energy", "force", "tracking", "joints", "run"]
    views = _blueprint_views(tabs)
    names = [v.name for v in views if isinstance(v, rrb.TimeSeriesView)]
    assert names == [spec.name for _, specs in PLOT_TABS for spec in specs]  # all present
    for name in names:
        assert UNIT.search(name), name
    power = next(v for v in views if v.name.startswith("power [W]"))
    contents = str(power.contents)
    for term in ("dVdt", "dVdt_predicted", "P_sampling", "P_joint_damping", "dVdt_positive"):
        assert f"monitor/{term}" in contents or f"markers/{term}" in contents, term
    force = next(v for v in views if v.name.startswith("sensor force [N]"))
    torque = next(v for v in views if v.name.startswith("sensor torque [N m]"))
    assert "sensor_torque" not in str(force.contents) and "sensor_force" not in str(torque.contents)


def test_every_series_has_a_unit_and_distinct_colours_within_its_view(pf_header) -> None:
    from dualarm_sim.recording.rerun_blueprint import PLOT_TABS, topic_parts

    parts = {p.entity: p for _, p, _ in topic_parts(pf_header)}
    for p in parts.values():
        assert len(p.colors) == len(p.names) and all(UNIT.search(n) for n in p.names), p
    for _, specs in PLOT_TABS:
        for spec in specs:
            colours = [c for e in spec.entities if e in parts for c in parts[e].colors]
            if len(colours) <= 12:  # joint views: 12 colours for 12 joints
                assert len(set(colours)) == len(colours), spec.name
    assert parts["control/pose_error_leader/position"].names[0] == "leader position x [m]"
    assert parts["control/sensor_torque"].names[2] == "sensor_torque z [N m]"
    assert parts["control/tau"].names[7] == "tau follower j2 [N m]"


def test_rerun_recording_holds_markers_arrow_labels_and_axes(runs, tmp_path) -> None:
    """The derived series exist in the .rrd: the setpoint-jump markers (PF force step), the
    residual at audited steps, the force arrow, world axes and the arm labels."""
    from rerun.chunk import RrdReader

    from dualarm_sim.recording import replay_to_rerun

    def temporal_rows(rrd: Path) -> dict[str, int]:
        out: dict[str, int] = {}
        for chunk in RrdReader(rrd).stream():
            if not chunk.is_static:
                out[chunk.entity_path] = out.get(chunk.entity_path, 0) + chunk.num_rows
        return out

    rrd = tmp_path / "pf.rrd"
    replay_to_rerun(runs["pf"] / "run.mcap", save=rrd, spawn=False)
    rows = temporal_rows(rrd)
    paths = {chunk.entity_path for chunk in RrdReader(rrd).stream()}
    expected = {
        "/markers/setpoint_jump",
        "/markers/residual_audited",
        "/events",
        "/world/sensor_force",
        "/world/axes",
        "/world/leader\\/shoulder_link/label",
        "/world/follower\\/shoulder_link/label",
        "/control/pose_error_leader/rotation",
    }
    assert expected <= paths, expected - paths
    assert rows["/markers/setpoint_jump"] == rows["/events"] == 1  # the one F_d step
    V_end = [
        value
        for chunk in RrdReader(rrd).stream()
        if chunk.entity_path == "/markers/V_end" and not chunk.is_static
        for (value,) in chunk.to_record_batch().column("Scalars:scalars").to_pylist()
    ]
    V = read_run(runs["pf"] / "run.mcap").field("/monitor", "V")
    assert V_end == [V[-1], V[-1]] and V[-1] < 0  # PF's V ends negative: a reference line
    rec = read_run(runs["pf"] / "run.mcap")
    assert rows["/markers/residual_audited"] == int(np.sum(rec.field("/monitor", "audited")))
    assert rows["/world/sensor_force"] == rec.tf_t_ns.size  # an arrow at every pose sample
    violated = tmp_path / "violated.rrd"
    replay_to_rerun(runs["violated"] / "run.mcap", save=violated, spawn=False)
    cases = [(rec, rows, 0), (read_run(runs["violated"] / "run.mcap"), temporal_rows(violated), 10)]
    for recorded, n_rows, least in cases:
        # a marker at every audited step with dV/dt - P_ref > 1 nW (certified runs may have a
        # few: the verdict's tolerance adds a relative term), many in the violated run
        audited = recorded.field("/monitor", "audited") > 0.5
        net = recorded.field("/monitor", "dVdt") - recorded.field("/monitor", "P_ref")
        positive = int(np.sum(audited & (net > 1e-9)))
        assert n_rows.get("/markers/dVdt_positive", 0) == positive >= least


# -- the wrench the law saw ------------------------------------------------------------------


def test_sensor_wrench_seen_is_what_the_sensor_chain_gave_the_law(runs) -> None:
    """realistic_sensor (noise, 150 Hz filter, 1 ms delay; 4 physics steps per control
    period): /control.sensor_wrench_seen is held over each period and equals the sensor chain
    run again on the true wrench at the sample states; it is not the true wrench."""
    from dualarm_sim.build import setup_run
    from dualarm_sim.controllers.sensing import SensorPipeline

    rec = read_run(runs["violated"] / "run.mcap")
    seen = rec.field("/control", "sensor_wrench_seen")
    true = np.hstack(
        [rec.field("/control", "sensor_force"), rec.field("/control", "sensor_torque")]
    )
    # The python reference's sensor chain, whatever backend made the run (the compiled law
    # keeps its own chain in plugin state: this also checks the two agree).
    setup = setup_run(
        load_scenario("realistic_sensor", ["run.duration=0.05", "controller.backend=python"])
    )
    period = setup.stepper.period_steps
    assert period == 4 and setup.stepper.sensor is not None
    samples = np.arange(0, rec.n_steps - 1, period)  # states where the law sampled
    held = np.repeat(samples, period)[: rec.n_steps - 1]
    np.testing.assert_array_equal(seen[:-1], seen[held])  # zero-order hold between samples
    np.testing.assert_array_equal(seen[-1], seen[-2])  # the last state holds the last sample
    chain = SensorPipeline(setup.stepper.sensor.params)
    expected = np.array([chain(true[k]) for k in samples])
    # The law measures F_s itself (controllers/base.py), the MCAP has the monitor's own
    # measurement of the same state: equal to round-off (1e-9 N on ~10 N).
    np.testing.assert_allclose(seen[samples], expected, rtol=0, atol=1e-9)
    assert np.max(np.abs(seen[samples] - true[samples])[:, :3]) > 0.1  # 0.2 N noise


def test_sensor_wrench_seen_is_the_true_wrench_in_continuous_mode(runs) -> None:
    rec = read_run(runs["pf"] / "run.mcap")
    seen = rec.field("/control", "sensor_wrench_seen")
    np.testing.assert_array_equal(seen[:, :3], rec.field("/control", "sensor_force"))
    np.testing.assert_array_equal(seen[:, 3:], rec.field("/control", "sensor_torque"))


def test_report_header_shows_stability_and_audited_fraction_when_the_summary_has_them(
    runs,
) -> None:
    """Issue 12 adds these summary fields; the header draws whatever the summary says."""
    summary = json.loads((runs["pp"] / "summary.json").read_text())
    summary.update(stability="stable (test value)", audited_fraction=0.987654)
    texts = _texts(draw_report(read_run(runs["pp"] / "run.mcap"), summary))
    assert any("stability: stable (test value)" in t for t in texts)
    assert any("audited fraction: 0.988" in t for t in texts)


def test_positive_markers_judge_dVdt_against_the_reference_power(tmp_path) -> None:
    """While the targets move, dV/dt > 0 is expected (THEORY 7: the claim is dV/dt <= P_ref),
    so the crosses mark dV/dt - P_ref > 1 nW, as the verdict judges: a carried load with
    thousands of steps of dV/dt > 1 nW gets none of them but where dV/dt - P_ref is."""
    from rerun.chunk import RrdReader

    from dualarm_sim.recording import replay_to_rerun

    path = "targets.path=[{t = 0.1, offset = [0, 0, 0]}, {t = 0.6, offset = [0, 0, 0.05]}]"
    out = _record(tmp_path, "pp_transport", "run.duration=0.7", path)
    rec = read_run(out / "run.mcap")
    audited = rec.field("/monitor", "audited") > 0.5
    dVdt, P_ref = rec.field("/monitor", "dVdt"), rec.field("/monitor", "P_ref")
    assert np.sum(audited & (dVdt > 1e-9)) > 100  # V rises while the load is carried
    rrd = tmp_path / "t.rrd"
    replay_to_rerun(out / "run.mcap", save=rrd, spawn=False)
    crosses = sum(
        chunk.num_rows
        for chunk in RrdReader(rrd).stream()
        if not chunk.is_static and chunk.entity_path == "/markers/dVdt_positive"
    )
    assert crosses == int(np.sum(audited & (dVdt - P_ref > 1e-9)))
    assert crosses < np.sum(audited & (dVdt > 1e-9)) / 10
