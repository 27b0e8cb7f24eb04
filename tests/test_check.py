"""`dualarm check`: golden-record regression check of the scenarios' summaries.

The "done means" of the check, end to end through the CLI entry point: a gain changed in one
scenario file makes the check fail with a table naming that scenario and metric, ``--update``
rewrites the record (printing its diff) and the check passes again; a version mismatch is
reported as a warning; and the shipped scenarios match dualarm_sim/golden/ (this is how the README's
``pytest`` runs ``dualarm check`` in CI).
"""

from __future__ import annotations

import math
import re
import shutil
import tomllib
from pathlib import Path

import pytest

from dualarm_sim import check
from dualarm_sim.check import CHECK_OVERRIDES, IGNORED, TOLERANCES, Tolerance
from dualarm_sim.cli import main
from dualarm_sim.paths import GOLDEN_DIR, SCENARIOS_DIR
from dualarm_sim.runner import run
from dualarm_sim.scenario import load_scenario

SHORT = ("--set", "run.duration=0.3")  # 300 steps: enough for a gain change to show


def table_rows(text: str) -> list[list[str]]:
    """The cells of each row of a rich table printed in ``text``."""
    return [
        [cell.strip() for cell in line.strip().strip("│").split("│")]
        for line in text.splitlines()
        if line.startswith("│")
    ]


@pytest.fixture()
def squeeze_copy(tmp_path: Path) -> Path:
    """A private copy of the shipped pp_squeeze scenario file."""
    path = tmp_path / "scenarios" / "pp_squeeze.toml"
    path.parent.mkdir()
    shutil.copy(SCENARIOS_DIR / "pp_squeeze.toml", path)
    return path


# ------------------------------------------------------------------- the done-means cycle
def test_gain_change_fails_then_update_passes(
    squeeze_copy: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Golden made -> check passes -> kp changed in the file -> check fails naming
    pp_squeeze and the metrics that moved -> --update prints the diff -> check passes."""
    golden = tmp_path / "golden"
    args = [str(squeeze_copy), "--golden", str(golden)]
    assert main(["check", *args, "--update", *SHORT]) == 0
    out = capsys.readouterr().out
    record = golden / "pp_squeeze.toml"
    assert "created" in out and record.is_file()
    raw = tomllib.loads(record.read_text())
    assert raw["overrides"] == [*CHECK_OVERRIDES["pp_squeeze"], "run.duration=0.3"]
    assert raw["metrics"]["steps"] == 300

    assert main(["check", *args]) == 0
    assert "passed" in capsys.readouterr().out

    text = squeeze_copy.read_text()
    assert 'strategy = "pp"\n' in text
    squeeze_copy.write_text(text.replace('strategy = "pp"\n', 'strategy = "pp"\nkp = 1500.0\n'))
    assert main(["check", *args]) == 1
    out = capsys.readouterr().out
    failed = {row[1] for row in table_rows(out) if row[0] == "pp_squeeze" and "FAIL" in row[-1]}
    # The squeeze force ks kp delta/(kp + 2 ks) and V0 = 1/2 kp-weighted mismatch both move.
    assert {"final_internal_force_N", "V0"} <= failed, out
    assert "FAILED" in out and "pp_squeeze" in out.splitlines()[-1] + out.splitlines()[-2]

    assert main(["check", *args, "--update", *SHORT]) == 0
    out = capsys.readouterr().out
    assert "updated" in out
    assert re.search(r"^-final_internal_force_N = ", out, re.M), out
    assert re.search(r"^\+final_internal_force_N = ", out, re.M), out

    assert main(["check", *args]) == 0
    assert "passed" in capsys.readouterr().out


def test_version_mismatch_is_reported(
    squeeze_copy: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A golden record made with another MuJoCo version: a warning line, not a failure."""
    golden = tmp_path / "golden"
    args = [str(squeeze_copy), "--golden", str(golden)]
    assert main(["check", *args, "--update", "--set", "run.duration=0.05"]) == 0
    record = golden / "pp_squeeze.toml"
    text = record.read_text()
    text, n = re.subn(r'^mujoco_version = ".*"$', 'mujoco_version = "3.0.0"', text, flags=re.M)
    assert n == 1
    record.write_text(text)
    capsys.readouterr()
    assert main(["check", *args]) == 0
    out = capsys.readouterr().out
    warnings = [line for line in out.splitlines() if line.startswith("warning:")]
    assert any("mujoco 3.0.0" in w and "pp_squeeze" in w for w in warnings), out


def test_check_overrides_recorded_and_applied(
    squeeze_copy: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """CHECK_OVERRIDES shortens the run when making the record, is written into it, and the
    check runs what the record says (a changed CHECK_OVERRIDES is a warning, not a new run)."""
    monkeypatch.setitem(CHECK_OVERRIDES, "pp_squeeze", ("run.duration=0.1",))
    golden = tmp_path / "golden"
    args = [str(squeeze_copy), "--golden", str(golden)]
    assert main(["check", *args, "--update"]) == 0
    raw = tomllib.loads((golden / "pp_squeeze.toml").read_text())
    assert raw["overrides"] == ["run.duration=0.1"] and raw["metrics"]["steps"] == 100
    monkeypatch.setitem(CHECK_OVERRIDES, "pp_squeeze", ("run.duration=0.2",))
    result = check.check_scenario("pp_squeeze", squeeze_copy, golden, [])
    assert result.ok and result.steps == 100
    assert any("CHECK_OVERRIDES says" in w for w in result.warnings)


def test_missing_golden_record_fails(
    squeeze_copy: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["check", str(squeeze_copy), "--golden", str(tmp_path / "none"), *SHORT]) == 1
    assert "no golden record" in capsys.readouterr().out


def test_unknown_scenario_is_bad_input(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["check", "no_such_scenario"]) == 2
    assert "unknown scenario" in capsys.readouterr().err


# ----------------------------------------------------------------------- tolerance table
def test_tolerance_kinds() -> None:
    exact, close = Tolerance("exact"), Tolerance("close", rel=1e-6, abs=1e-9)
    log, steps = Tolerance("log", factor=2.0, abs=1e-9), Tolerance("steps", steps=3)
    assert exact.passes("certified", "certified", None)
    assert not exact.passes("certified", "violated", None)
    assert not exact.passes(0, 0.0, None)  # an int metric turned float is a change
    assert close.passes(1.0, 1.0 + 9e-7, None) and not close.passes(1.0, 1.0 + 2e-6, None)
    assert close.passes(0.0, 5e-10, None) and not close.passes(0.0, 5e-9, None)
    assert log.passes(1e-7, 1.9e-7, None) and not log.passes(1e-7, 2.1e-7, None)
    assert log.passes(1e-12, 5e-10, None)  # both below the floor
    assert steps.passes(1.0, 1.003, 0.001) and not steps.passes(1.0, 1.0045, 0.001)
    for tol in (exact, close, log, steps):
        assert tol.passes(None, None, 0.001) and not tol.passes(None, 1.0, 0.001)
    assert close.passes(math.nan, math.nan, None) and not close.passes(math.nan, 1.0, None)


def test_tolerance_table_covers_every_summary_key(tmp_path: Path) -> None:
    """Every summary key is compared (a TOLERANCES row per flat metric) or deliberately
    ignored with a reason, and every row is used; run on a case with a setpoint jump and a
    load path (whose `tracking` block only such runs have)."""
    scenario = load_scenario(
        "pp_step",
        [
            "run.duration=0.05",
            "targets.steps=[{t = 0.02, offset = [0.0, 0.0, 0.01]}]",
            "targets.path=[{t = 0.04, offset = [0.0, 0.0, 0.01]}]",
        ],
    )
    summary = run(scenario, out_dir=tmp_path).summary
    flat = check.flatten_summary(summary)
    uncovered = [m for m in flat if check.tolerance_key(m) is None]
    assert not uncovered, f"add TOLERANCES rows (check.py) for {uncovered}"
    assert set(summary) <= set(IGNORED) | {m.split(".")[0] for m in flat}
    used = {check.tolerance_key(m) for m in flat}
    assert used == set(TOLERANCES), f"unused rows: {set(TOLERANCES) - used}"
    assert "wall_time_s" in IGNORED and "wall_time_s" not in flat


# ------------------------------------------------------------------- CI: shipped scenarios
def test_golden_records_match_shipped_scenarios() -> None:
    """One golden record per shipped scenario, made with the overrides CHECK_OVERRIDES says."""
    shipped = {p.stem for p in SCENARIOS_DIR.glob("*.toml")}
    records = {p.stem for p in GOLDEN_DIR.glob("*.toml")}
    assert records == shipped, "run `dualarm check --update` (dualarm_sim/golden/)"
    assert set(CHECK_OVERRIDES) == shipped
    for name in shipped:
        raw = tomllib.loads((GOLDEN_DIR / f"{name}.toml").read_text())
        assert tuple(raw["overrides"]) == CHECK_OVERRIDES[name], name


def test_dualarm_check_passes_on_shipped_scenarios(capsys: pytest.CaptureFixture[str]) -> None:
    """`dualarm check` over every shipped scenario against dualarm_sim/golden/ exits 0."""
    status = main(["check"])
    out = capsys.readouterr().out
    assert status == 0, out
    assert f"{len(list(SCENARIOS_DIR.glob('*.toml')))} scenarios" in out


def test_a_users_scenario_file_keeps_its_golden_beside_it_and_hints_work_as_printed(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """Without --golden, a scenario file's record is <its directory>/golden/<name>.toml (never
    the installed package), and each command the check prints, run as printed, does what it
    says: the missing-record hint creates it, the FAILED hint updates it."""
    import shlex

    monkeypatch.chdir(tmp_path)
    (tmp_path / "proj").mkdir()
    case = tmp_path / "proj" / "my_case.toml"
    case.write_text('[run]\nduration = 0.1\n[controller]\nstrategy = "pp"\n')
    packaged = sorted(p.name for p in GOLDEN_DIR.iterdir())

    def hinted(out: str, prefix: str) -> list[str]:
        """The command after ``prefix`` on a printed line (up to a closing backtick)."""
        line = next(line for line in out.splitlines() if prefix in line)
        return shlex.split(line.split(prefix, 1)[1].split("`")[0])

    assert main(["check", "proj/my_case.toml"]) == 1
    out = capsys.readouterr().out
    assert "no golden record at proj/golden/my_case.toml" in out, out
    argv = hinted(out, "create it with: ")
    assert argv == ["dualarm", "check", "proj/my_case.toml", "--update"]
    assert main(argv[1:]) == 0
    capsys.readouterr()
    assert (tmp_path / "proj" / "golden" / "my_case.toml").is_file()
    assert main(["check", "proj/my_case.toml"]) == 0
    assert "passed" in capsys.readouterr().out

    case.write_text(case.read_text().replace('"pp"\n', '"pp"\nkp = 1500.0\n'))
    assert main(["check", "proj/my_case.toml"]) == 1
    argv = hinted(capsys.readouterr().out, "after a deliberate change run `")
    assert argv == ["dualarm", "check", "proj/my_case.toml", "--update"]
    assert main(argv[1:]) == 0 and main(["check", "proj/my_case.toml"]) == 0
    capsys.readouterr()

    # an explicit --golden travels into the hint
    assert main(["check", "proj/my_case.toml", "--golden", "elsewhere"]) == 1
    argv = hinted(capsys.readouterr().out, "create it with: ")
    assert argv[2:] == ["proj/my_case.toml", "--golden", "elsewhere", "--update"]
    assert sorted(p.name for p in GOLDEN_DIR.iterdir()) == packaged  # the package untouched


# ------------------------------------------------------- each tolerance, at its boundary
# The largest change of each metric that the check must still reject: what a regression of
# the physics or the monitor looks like (independent of TOLERANCES, so widening a tolerance
# past it, e.g. 1000x, fails here). Kinds as in Tolerance; "close": rel * |golden| + abs.
MUST_CATCH: dict[str, tuple[str, float, float]] = {
    # Equilibria and energies: a gain change of 1e-4 moves them by >= 1e-4 relative (the
    # TOLERANCES comment); components that are zero at equilibrium by >= 1e-5 N, 1e-6 N m,
    # 1e-8 m, 1e-8 J.
    "final_internal_force_N": ("close", 1e-4, 1e-5),
    "final_sensor_force_N": ("close", 1e-4, 1e-5),
    "final_sensor_torque_Nm": ("close", 1e-4, 1e-6),
    "final_position_error_m": ("close", 1e-4, 1e-8),
    "V0": ("close", 1e-4, 1e-8),
    "V_end": ("close", 1e-4, 1e-8),
    "V_min": ("close", 1e-4, 1e-8),
    "setpoint_jumps.dV_J": ("close", 1e-4, 1e-8),
    "V_hessian_min_eig": ("close", 1e-4, 1e-5),
    "V_hessian_max_eig": ("close", 1e-4, 1e-5),
    # Largest dV/dt: 1 % or 10 uW, still far below the verdict's own tolerance.
    "max_dVdt": ("close", 1e-2, 1e-5),
    # One audited step in a hundred beyond the dV/dt tolerance.
    "frac_steps_dVdt_positive": ("close", 0.0, 1e-2),
    # Configuration echoes and scheduled times: constants, any change above round-off.
    "timestep": ("close", 1e-10, 0.0),
    "setpoint_jumps.t_s": ("close", 1e-10, 0.0),
    "audit_tolerance": ("close", 1e-10, 0.0),
    # Residuals and mismatches: a factor 3 (an integrator or monitor change moves them by
    # decades), above 1e-8.
    "audit_residual_rel_rms": ("log", 3.0, 1e-8),
    "audit_residual_rel_max": ("log", 3.0, 1e-8),
    "mujoco_energy_mismatch": ("log", 3.0, 1e-8),
    "max_violation_W": ("log", 3.0, 1e-5),
    # Threshold crossings: ten physics steps.
    "diverged_at_s": ("steps", 10.0, 0.0),
    "first_violation_s": ("steps", 10.0, 0.0),
    "converged_at_s": ("steps", 10.0, 0.0),
    "discrete_first_increase_s": ("steps", 10.0, 0.0),
    "tracking.lag_s": ("steps", 10.0, 0.0),
    # Evidence (monitor/evidence.py): ten states in 1e4 of coverage or late saturation; the
    # growth and the discrete audit's excess and closure by a factor 3 above their floors.
    "audited_fraction": ("close", 0.0, 1e-3),
    "late_saturated_fraction": ("close", 0.0, 1e-2),
    "V_growth_J": ("log", 3.0, 1e-8),
    "V_growth_rel": ("log", 3.0, 1e-8),
    "discrete_max_excess_J": ("log", 3.0, 1e-11),
    "discrete_residual_rel": ("log", 3.0, 1e-8),
    # Tracking of a load path: as the equilibria (a gain change of 1e-4 moves them by more),
    # the path's scheduled end as a constant.
    "tracking.path_end_s": ("close", 1e-10, 0.0),
    "tracking.path_error_rms_m": ("close", 1e-4, 1e-8),
    "tracking.path_error_peak_m": ("close", 1e-4, 1e-8),
    "tracking.path_angle_error_peak_rad": ("close", 1e-4, 1e-8),
    "tracking.internal_force_min_N": ("close", 1e-4, 1e-5),
    "tracking.internal_force_max_N": ("close", 1e-4, 1e-5),
}


def _changed(value: object) -> object:
    """Another value of an "exact" metric's type."""
    if isinstance(value, bool):
        return not value
    if isinstance(value, int):
        return value + 1
    if isinstance(value, str):
        return "diverged" if value != "diverged" else "certified"
    return 0.0  # None: any value is a change


def _nudged(tol: Tolerance, g: float, dt: float, factor: float) -> float:
    """``g`` moved by ``factor`` times the tolerance's allowance (upwards)."""
    if tol.kind == "close":
        return g + factor * (tol.rel * abs(g) + tol.abs)
    if tol.kind == "log":
        return max(abs(g), tol.abs) * tol.factor**factor
    assert tol.kind == "steps"
    return g + factor * tol.steps * dt


def _golden_metrics() -> list[tuple[str, str, object, float]]:
    out = []
    for path in sorted(GOLDEN_DIR.glob("*.toml")):
        golden = check.read_golden(path)
        assert golden is not None
        dt = float(golden.metrics["timestep"])
        out += [(path.stem, m, v, dt) for m, v in golden.metrics.items()]
    return out


def test_each_golden_metric_fails_just_past_its_tolerance_and_passes_just_inside() -> None:
    """Every metric of every shipped golden record, moved to 0.99x of its allowance, passes;
    to 1.01x (steps: 3.03 steps for 3), fails; an "exact" metric changed at all fails."""
    n_checked = 0
    for name, metric, g, dt in _golden_metrics():
        key = check.tolerance_key(metric)
        assert key is not None, metric
        tol = TOLERANCES[key]
        if tol.kind == "exact" or g is None:
            assert tol.passes(g, g, dt) and not tol.passes(g, _changed(g), dt), (name, metric)
            continue
        g = float(g)  # type: ignore[arg-type]
        inside, past = _nudged(tol, g, dt, 0.99), _nudged(tol, g, dt, 1.01)
        assert inside != g and past != inside, (name, metric)  # representable nudges
        assert tol.passes(g, inside, dt), (name, metric, g, inside)
        assert not tol.passes(g, past, dt), (name, metric, g, past)
        n_checked += 1
    assert n_checked > 100  # 8 records x ~25 numeric metrics


def test_tolerances_reject_the_changes_they_exist_to_catch() -> None:
    """Every golden metric moved by its MUST_CATCH change fails the check, so no tolerance
    can be widened (e.g. 1000x) past what a regression looks like without failing here."""
    assert set(MUST_CATCH) | {k for k, t in TOLERANCES.items() if t.kind == "exact"} == set(
        TOLERANCES
    )
    # Values no shipped record has (none diverges; their energies agree to ~1e-11; no
    # sampled one has a rising period; certified runs' growth is round-off).
    extra = [("diverged run", "diverged_at_s", 1.234, 1e-3),
             ("energy disagreement", "mujoco_energy_mismatch", 1e-7, 1e-3),
             ("rising period", "discrete_first_increase_s", 0.5, 2.5e-4),
             ("rising period", "discrete_max_excess_J", 1e-6, 2.5e-4),
             ("growing run", "V_growth_J", 1e-3, 1e-3),
             ("growing run", "V_growth_rel", 1e-2, 1e-3)]  # fmt: skip
    exercised = set()
    for name, metric, g, dt in _golden_metrics() + extra:
        key = check.tolerance_key(metric)
        assert key is not None
        if key not in MUST_CATCH or g is None:
            continue
        kind, a, b = MUST_CATCH[key]
        g = float(g)  # type: ignore[arg-type]
        if kind == "close":
            moved = g + a * abs(g) + b
        elif kind == "log":
            if abs(g) < b:
                continue  # below the level where a change must show (round-off)
            moved = g * a
        else:
            moved = g + a * dt
        assert not TOLERANCES[key].passes(g, moved, dt), (name, metric, g, moved)
        exercised.add(key)
    assert exercised == set(MUST_CATCH), set(MUST_CATCH) - exercised
