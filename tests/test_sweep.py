"""`dualarm sweep`: grid syntax, factorial and seeded sampling, the resumable table, the
local-process and Dask backends, the stability map, and refusals before anything runs.

Sweeps here are 4 points of 0.2 s (200 physics steps) each, so the suite stays fast; tables
are compared row by row in point-id order, every column but wall_time_s, as text: floats are
written as shortest round-trip reprs, so equal text means bit-equal results.
"""

from __future__ import annotations

import json
import math
import re
import shutil
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from dualarm_sim import cli
from dualarm_sim.scenario import ScenarioError
from dualarm_sim.sweep import (
    GridError,
    SweepSpec,
    execute,
    factorial_points,
    make_map,
    maps,
    parse_grid,
    parse_grids,
    plan_sweep,
    read_table,
    run_sweep,
    sample_points,
)

SHORT = ("run.duration=0.2",)
GRID = ("controller.kv=80:120:lin2", "model.ks=1e3:1e5:log2")  # 4 points
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
SINGULAR_OFFSET = "[0.0, -0.5, 0.5, 0.5, -0.5, 0.0]"  # the build refuses it (test_runner.py)


def rows_by_id(sweep_dir: Path) -> list[dict[str, str]]:
    """The table's rows in point-id order, without wall_time_s."""
    _, rows = read_table(sweep_dir)
    out = [{k: v for k, v in r.items() if k != "wall_time_s"} for r in rows]
    return sorted(out, key=lambda r: int(r["point_id"]))


@pytest.fixture(scope="module")
def plan() -> execute.SweepPlan:
    return plan_sweep(SweepSpec("pp_hold", grids=GRID, sets=SHORT))


@pytest.fixture(scope="module")
def local_sweep(plan: execute.SweepPlan, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The reference: the plan run uninterrupted on a pool of 2 local processes."""
    out = tmp_path_factory.mktemp("local")
    result = run_sweep(plan, out, workers=2)
    assert result.complete and result.n_new == 4 and not result.interrupted
    return out


# ---------------------------------------------------------------------------- grid syntax
def test_log_lin_and_list_axes() -> None:
    log = parse_grid("model.ks=1e3:1e7:log5")
    assert log.kind == "log" and log.values == (1e3, 1e4, 1e5, 1e6, 1e7)
    kf = parse_grid("controller.kf=0.5:50:log10").values
    assert len(kf) == 10 and kf[0] == 0.5 and kf[-1] == 50.0
    np.testing.assert_allclose(np.diff(np.log(kf)), math.log(100) / 9, rtol=1e-10)
    lin = parse_grid("run.duration=0.1:0.3:lin3")
    assert lin.kind == "lin" and lin.values == (0.1, 0.2, 0.3)  # rounded: not 0.20000000000000001
    assert parse_grid("model.ks=5:5:lin1").values == (5.0,)
    assert parse_grid("model.integrator=Euler,RK4").values == ("Euler", "RK4")
    assert parse_grid("controller.kf=1, 2.5").values == (1, 2.5)
    kp = parse_grid("controller.kp=[1,2,3],[4, 5, 6]")
    assert kp.kind == "list" and kp.values == ([1, 2, 3], [4, 5, 6])
    assert parse_grid(kp.text) == kp  # the canonical text parses back to the same axis


@pytest.mark.parametrize(
    ("text", "why"),
    [
        ("model.ks", "expected KEY=LO:HI:logN"),
        ("ks=1:2:lin3", "expected KEY=LO:HI:logN"),
        ("model.ks=", "no values"),
        ("model.ks=1:2", "a range must be"),
        ("model.ks=1:2:exp3", "a range must be"),
        ("model.ks=1:2:log0", "integer >= 1"),
        ("model.ks=1:2:logx", "integer >= 1"),
        ("model.ks=0:2:log3", "LO > 0 and HI > 0"),
        ("model.ks=a:2:lin3", "LO 'a' is not a number"),
        ("model.ks=3:3:lin2", "equal"),
        ("model.ks=1,,2", "empty item"),
        ("model.ks=1,1", "repeats"),
    ],
)
def test_malformed_grid_is_refused_in_one_line(text: str, why: str) -> None:
    with pytest.raises(GridError) as exc:
        parse_grid(text)
    msg = str(exc.value)
    assert msg.startswith(f"--grid {text}: ") and why in msg and "\n" not in msg


def test_a_key_swept_twice_or_no_axis_is_refused() -> None:
    with pytest.raises(ScenarioError, match=r"model\.ks: the key is swept twice"):
        parse_grids(["model.ks=1,2", "model.ks=3:4:lin2"])
    with pytest.raises(ScenarioError, match="at least one axis"):
        parse_grids([])


# ----------------------------------------------------------------------- points and plans
def test_full_factorial_has_every_combination_in_c_order() -> None:
    axes = parse_grids(["model.ks=1e3:1e4:log2", "controller.kv=1:3:lin3", "model.kr=1,2,3,4"])
    points = factorial_points(axes)
    assert [p.id for p in points] == list(range(24))
    assert len({p.values for p in points}) == 24
    assert points[0].values == (1e3, 1.0, 1) and points[1].values == (1e3, 1.0, 2)
    assert points[-1].values == (1e4, 3.0, 4)
    plan = plan_sweep(SweepSpec("pp_hold", grids=tuple(a.text for a in axes), sets=SHORT))
    assert len(plan.scenarios) == 24
    s = plan.scenarios[23]
    assert (s.model.ks, s.controller.kv, s.model.kr, s.run.duration) == (1e4, (3.0,) * 3, 4, 0.2)


def test_random_sampling_is_reproducible_and_log_uniform() -> None:
    axes = parse_grids(["model.ks=1e3:1e7:log9", "controller.kv=10:20:lin2", "model.kr=1,2,3"])
    a, b = sample_points(axes, 2000, seed=7), sample_points(axes, 2000, seed=7)
    assert a == b and a != sample_points(axes, 2000, seed=8)
    ks = np.array([p.values[0] for p in a])
    kv = np.array([p.values[1] for p in a])
    assert ks.min() >= 1e3 and ks.max() <= 1e7 and kv.min() >= 10 and kv.max() <= 20
    assert abs(np.mean(ks < 1e5) - 0.5) < 0.05  # log-uniform: half below the geometric middle
    assert abs(np.mean(kv < 15) - 0.5) < 0.05
    assert {p.values[2] for p in a} == {1, 2, 3}
    with pytest.raises(ScenarioError, match="--samples"):
        sample_points(axes, 0, seed=1)


def test_a_bad_point_names_its_grid_key() -> None:
    with pytest.raises(ScenarioError) as exc:
        plan_sweep(SweepSpec("pp_hold", grids=("model.ks=-1:1:lin3",)))
    assert str(exc.value).startswith("--grid model.ks=-1.0: model.ks: must be a number > 0")


# ------------------------------------------------------------------------ running, resume
def test_interrupted_and_resumed_sweep_equals_uninterrupted(
    plan: execute.SweepPlan, local_sweep: Path, tmp_path: Path
) -> None:
    """Stop after 1 point (in this process), add a torn last line as a kill while writing
    would leave, resume on 2 processes: the table equals the uninterrupted one."""
    first = run_sweep(plan, tmp_path, workers=0, max_points=1)
    assert (first.n_done, first.n_new, first.complete) == (1, 1, False)
    with open(tmp_path / "sweep.csv", "a") as table:
        table.write("3,120.0,100000.0,certi")  # torn: no newline
    assert len(read_table(tmp_path)[1]) == 1
    second = run_sweep(plan, tmp_path, workers=2)
    assert (second.n_done, second.n_new, second.complete) == (4, 3, True)
    assert rows_by_id(tmp_path) == rows_by_id(local_sweep)
    again = run_sweep(plan, tmp_path, workers=2)  # complete: nothing to run
    assert again.n_new == 0 and rows_by_id(tmp_path) == rows_by_id(local_sweep)
    rows = rows_by_id(tmp_path)
    assert {(r["verdict"], r["status"], r["error"]) for r in rows} == {
        ("certified", "completed", "")
    }
    if execute.linearize_available():  # dualarm_sim.linearize: per-step rho of pp_hold < 1
        assert all(0 < float(r["spectral_radius"]) < 1 for r in rows)
        assert {r["linearized_verdict"] for r in rows} == {"stable"}
    else:  # the seam: missing, never made up
        assert {(r["spectral_radius"], r["linearized_verdict"]) for r in rows} == {("", "")}


def test_resume_with_a_different_grid_is_refused(local_sweep: Path) -> None:
    other = plan_sweep(SweepSpec("pp_hold", grids=("controller.kv=80:120:lin3",), sets=SHORT))
    with pytest.raises(ScenarioError, match=r"holds a different sweep \(grid"):
        run_sweep(other, local_sweep, workers=0)
    longer = plan_sweep(SweepSpec("pp_hold", grids=GRID, sets=("run.duration=0.3",)))
    with pytest.raises(ScenarioError, match="resolved base scenario"):
        run_sweep(longer, local_sweep, workers=0)


def test_resume_notes_a_changed_source(local_sweep: Path, tmp_path: Path) -> None:
    plan = plan_sweep(SweepSpec("pp_hold", grids=GRID, sets=SHORT))
    copy = tmp_path / "copy"
    shutil.copytree(local_sweep, copy)
    header = json.loads((copy / "sweep.json").read_text())
    header["source_sha256"] = "0" * 64
    (copy / "sweep.json").write_text(json.dumps(header))
    result = run_sweep(plan, copy, workers=0)
    assert result.n_new == 0 and rows_by_id(copy) == rows_by_id(local_sweep)
    assert any("source changed" in note for note in result.notes)


@pytest.mark.parametrize("processes", [False, True], ids=["threads", "processes"])
def test_dask_local_cluster_gives_the_local_table(
    plan: execute.SweepPlan, local_sweep: Path, tmp_path: Path, processes: bool
) -> None:
    """Two workers in this process (runs serialised by run_point's lock: MuJoCo's control
    callback is process-global) or in two processes: the same table as the local pool."""
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(
        n_workers=2, processes=processes, threads_per_worker=1, dashboard_address=None
    ) as cluster:
        result = run_sweep(plan, tmp_path, scheduler=cluster.scheduler_address)
    assert result.complete and result.n_new == 4
    assert rows_by_id(tmp_path) == rows_by_id(local_sweep)


def test_table_and_header_hold_the_spec(plan: execute.SweepPlan, local_sweep: Path) -> None:
    header, rows = read_table(local_sweep)
    assert list(rows[0]) == ["point_id", "controller.kv", "model.ks", *execute.RESULT_COLUMNS]
    assert [r["point_id"] for r in rows] == ["0", "1", "2", "3"]  # sorted once complete
    assert [(r["controller.kv"], r["model.ks"]) for r in rows] == [
        ("80.0", "1000.0"), ("80.0", "100000.0"), ("120.0", "1000.0"), ("120.0", "100000.0"),
    ]  # fmt: skip
    assert header["scenario"] == "pp_hold" and header["grid_args"] == list(GRID)
    assert header["sampling"] == {"mode": "factorial", "n_points": 4}
    assert "duration = 0.2" in header["base_scenario_toml"]
    assert header["versions"]["mujoco_version"] and header["versions"]["dask_version"]
    assert all(float(r["wall_time_s"]) > 0 for r in rows)


def test_a_point_the_build_refuses_is_an_error_row(tmp_path: Path) -> None:
    grid = (f"initial.leader_qpos_offset=[0,0,0,0,0,0],{SINGULAR_OFFSET}",)
    plan = plan_sweep(SweepSpec("pp_hold", grids=grid, sets=SHORT))
    result = run_sweep(plan, tmp_path, workers=0)
    ok, bad = rows_by_id(tmp_path)
    assert ok["verdict"] == "certified" and ok["error"] == ""
    assert (bad["verdict"], bad["status"]) == ("error", "error")
    assert "the start is singular for the leader" in bad["error"]
    assert result.counts == {"certified": 1, "error": 1}
    assert make_map(tmp_path, plan.keys[0]).read_bytes().startswith(PNG_MAGIC)  # a strip


def test_an_internal_error_is_shown_then_rerun_on_resume(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from dualarm_sim import runner

    real_run = runner.run

    def flaky(scenario, **kwargs):
        if scenario.model.ks > 1e4:
            raise RuntimeError("boom\nsecond line")
        return real_run(scenario, **kwargs)

    plan = plan_sweep(SweepSpec("pp_hold", grids=("model.ks=1e3:1e5:log2",), sets=SHORT))
    monkeypatch.setattr(runner, "run", flaky)
    # one runner.run per point (rollout groups step without it: test_sweep_rollout.py)
    first = run_sweep(plan, tmp_path, workers=0, rollout_threads=0)
    assert first.counts == {"certified": 1, "error": 1}
    failed = rows_by_id(tmp_path)[1]
    assert (failed["status"], failed["error"]) == ("failed", "RuntimeError: boom second line")
    monkeypatch.setattr(runner, "run", real_run)
    second = run_sweep(plan, tmp_path, workers=0, rollout_threads=0)
    assert second.n_new == 1 and second.counts == {"certified": 2}
    assert [r["status"] for r in rows_by_id(tmp_path)] == ["completed", "completed"]


# ---------------------------------------------------------------------------- maps, CLI
def test_map_png_is_written(local_sweep: Path) -> None:
    path = make_map(local_sweep, "controller.kv", "model.ks")
    assert path == local_sweep / "map_controller.kv__model.ks.png"
    assert path.read_bytes().startswith(PNG_MAGIC) and path.stat().st_size > 10_000


def test_rho_panel_and_boundary_with_a_stand_in_linearizer(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The rho panel and the rho = 1 contour, with a stand-in for dualarm_sim.linearize (a
    test double, so the drawing is exercised before the real module lands)."""

    def stand_in(scenario):  # rho = kv / 100: 1 between kv = 80 and 120
        return SimpleNamespace(spectral_radius=scenario.controller.kv[0] / 100, verdict="x")

    monkeypatch.setattr(execute, "_linearize", stand_in)
    plan = plan_sweep(SweepSpec("pp_hold", grids=GRID, sets=("run.duration=0.05",)))
    run_sweep(plan, tmp_path, workers=0)
    rows = rows_by_id(tmp_path)
    assert [r["spectral_radius"] for r in rows] == ["0.8", "0.8", "1.2", "1.2"]
    # plot coordinates: kv (a lin axis) as is, ks (a log axis) as log10; rho[ks, kv]
    tx, ty = np.array([80.0, 120.0]), np.log10([1e3, 1e5])
    lines = maps._boundary_grid(tx, ty, np.array([[0.8, 1.2], [0.8, 1.2]]))
    assert len(lines) == 1
    np.testing.assert_allclose(lines[0][:, 0], 100.0)  # the contour sits at kv = 100
    path = make_map(tmp_path, "controller.kv", "model.ks")
    assert path.read_bytes().startswith(PNG_MAGIC)


def test_rho_colour_scale_is_logarithmic_and_diverges_at_one() -> None:
    """rho = 1 maps to the middle; each side is logarithmic over its own range."""
    from matplotlib.colors import FuncNorm

    norm = maps.LogDivergingNorm(0.99, 100.0)
    assert isinstance(norm, FuncNorm)
    u = norm(np.array([0.99, math.sqrt(0.99), 1.0, 10.0, 100.0]))
    # log10(10) / log10(100) = 1/2 of the upper half: exact up to float rounding (1e-12).
    np.testing.assert_allclose(u, [0.0, 0.25, 0.5, 0.75, 1.0], atol=1e-12)
    cmap = maps.rho_cmap()
    below, above = cmap(norm(0.9999)), cmap(norm(1.0001))
    assert below[1] > below[0] and above[0] > above[1]  # green just below 1, red-orange above


def test_map_structure_units_grid_points_caption(local_sweep: Path) -> None:
    """Both axes carry the key's unit, every grid point is drawn, the caption names the
    scenario and the --set overrides, and the rho panel (if any) is log-normalised."""
    import matplotlib.pyplot as plt
    from matplotlib.colors import FuncNorm

    fig = maps.draw_map(local_sweep, "controller.kv", "model.ks")
    try:
        panels = [ax for ax in fig.get_axes() if ax.get_title()]
        for ax in panels:
            assert ax.get_xlabel() == "controller.kv [N s/m]"
            assert ax.get_ylabel() == "model.ks [N/m] (log)"
            dots = [line for line in ax.get_lines() if line.get_label() == "grid point"]
            assert len(dots) == 1 and len(dots[0].get_xdata()) == 4
            assert sorted(dots[0].get_xdata()) == [80.0, 80.0, 120.0, 120.0]
        texts = [t.get_text() for t in fig.texts]
        assert any("scenario pp_hold" in t and "--set run.duration=0.2" in t for t in texts)
        assert any("integrator RK4" in t and "duration 0.2 s" in t for t in texts)
        rho_panels = [ax for ax in panels if "spectral radius" in ax.get_title()]
        _, rows = read_table(local_sweep)
        has_rho = any(r["spectral_radius"] for r in rows)
        assert len(rho_panels) == int(has_rho)
        for ax in rho_panels:
            assert isinstance(ax.collections[0].norm, FuncNorm)
    finally:
        plt.close(fig)


def test_plot_margin_draws_rho_against_the_parameter_with_the_boundary() -> None:
    ks = np.geomspace(1e5, 1e7, 5)
    rho = np.array([0.999, 0.9992, 0.9995, 2.0, 40.0])
    fig = maps.plot_margin(ks, rho, 3.9e6, param="model.ks", log_x=True, caption_text="pp_hold")
    (ax,) = fig.get_axes()
    assert (
        ax.get_xlabel() == "model.ks [N/m] (log)" and ax.get_ylabel() == "spectral radius rho [-]"
    )
    assert ax.get_xscale() == "log" and ax.get_yscale() == "function"
    by_label = {line.get_label(): line for line in ax.get_lines()}
    assert list(by_label["rho < 1 (stable)"].get_ydata()) == [0.999, 0.9992, 0.9995]
    assert list(by_label["rho >= 1 (unstable)"].get_ydata()) == [2.0, 40.0]
    assert by_label["boundary model.ks = 3.9e+06"].get_xdata()[0] == 3.9e6
    assert list(by_label["rho = 1"].get_ydata()) == [1.0, 1.0]
    with pytest.raises(ValueError, match="same 1-D shape"):
        maps.plot_margin(ks, rho[:2], param="model.ks")


def test_cli_sweep_writes_table_json_and_maps(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "sweep"
    args = ["sweep", "pp_hold", "--grid", "model.ks=1e3:1e5:log2", "--grid", "model.kr=40,60"]
    args += ["--grid", "controller.kv=100,120", "--set", "run.duration=0.05", "--workers", "0"]
    code = cli.main([*args, "--out", str(out), "--quiet", "--map", "model.kr,controller.kv"])
    text = capsys.readouterr().out
    assert code == 0 and "8/8 points in the table" in text
    # The throughput line: 8 points x 50 steps over the command's wall time, on 1 core. Its
    # numbers must be consistent: steps/s = 50 x points/s (to the printed rounding, 3 %).
    m = re.search(
        r"throughput: ([\d.]+) points/s, ([\d,]+) physics steps/s = ([\d.]+) x "
        r"\(1 cores x raw mj_step ([\d,]+) steps/s\)",
        text,
    )
    assert m is not None, text
    pps, sps, ratio, raw = (float(g.replace(",", "")) for g in m.groups())
    assert pps > 0 and sps == pytest.approx(50 * pps, rel=0.03)
    assert ratio == pytest.approx(sps / raw, rel=0.03, abs=1e-3) and 0 < ratio < 1
    assert (out / "sweep.csv").is_file() and (out / "sweep.json").is_file()
    assert (out / "map_model.kr__controller.kv.png").read_bytes().startswith(PNG_MAGIC)
    worst = make_map(out, "model.ks", "model.kr", reduce="first")  # sliced at kv = 100
    assert worst.is_file()
    samples = tmp_path / "samples"
    code = cli.main([*args, "--samples", "5", "--seed", "3", "--out", str(samples), "--quiet"])
    assert code == 0 and (samples / "map_model.ks__model.kr.png").is_file()
    assert len(read_table(samples)[1]) == 5


@pytest.mark.parametrize(
    ("extra", "needle"),
    [
        (["--grid", "model.kss=1:2:lin2"], "--grid model.kss=1.0: unknown key model.kss"),
        (["--grid", "modle.ks=1:2:lin2"], "--grid modle.ks=1.0: unknown table [modle]"),
        (["--grid", "model.ks=1:2"], "--grid model.ks=1:2: a range must be"),
        (["--grid", "model.ks=1:2:lin2", "--map", "model.kr,model.ks"], "--map model.kr,model.ks"),
        (["--grid", "model.ks=1:2:lin2", "--set", "model.kr=-1"], "model.kr: must be a number"),
        (["--grid", "model.ks=1:2:lin2", "--rollout-threads", "-1"], "--rollout-threads: must"),
    ],
)
def test_cli_refuses_bad_input_in_one_line_before_running(
    extra: list[str], needle: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "never"
    code = cli.main(["sweep", "pp_hold", *extra, "--out", str(out), "--workers", "0"])
    err = capsys.readouterr().err
    assert code == 2 and needle in err, err
    assert err.count("\n") == 1 and err.startswith("dualarm: error: ")
    assert not out.exists()


def test_throughput_ratio_and_unmeasured_raw_rate() -> None:
    """steps/s over cores x raw: 8 points x 1000 steps in 2 s on 2 cores against 10000 raw
    steps/s is 4000 / 20000 = 0.2; without a raw rate the line says so instead of a ratio."""
    from dualarm_sim.sweep.throughput import Throughput

    t = Throughput(points=8, steps=8000, wall_s=2.0, cores=2, raw_rate=10_000.0)
    assert (t.points_per_s, t.steps_per_s, t.ratio) == (4.0, 4000.0, 0.2)
    assert "= 0.200 x (2 cores x raw mj_step 10,000 steps/s)" in t.line()
    unmeasured = Throughput(points=8, steps=8000, wall_s=2.0, cores=2, raw_rate=math.nan)
    assert "raw mj_step not measured" in unmeasured.line()
