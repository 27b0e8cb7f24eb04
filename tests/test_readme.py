"""One source of truth per fact: what README.md quotes is tied to the code that decides it.

Driven by the code, so a key, verdict, topic field or summary field added there must get
its README row (and a row whose key is gone fails): the scenario-key table against the schema
in scenario.py (key, unit, default), the verdict table and the tolerances it quotes against
monitor/verdict.py, the topic table against the recorded layouts, the summary.json table
against a run's summary, the Quickstart's expected verdicts against the golden records.
"""

from __future__ import annotations

import math
import re
import tomllib
from dataclasses import MISSING, fields
from pathlib import Path
from typing import Any

import pytest

import dualarm_sim
from dualarm_sim import scenario as sc
from dualarm_sim.monitor import verdict
from dualarm_sim.monitor.energy_monitor import MONITOR_FIELDS
from dualarm_sim.paths import GOLDEN_DIR
from dualarm_sim.runner import CONTROL_FIELDS, QVEL_RUNAWAY

README = (Path(__file__).resolve().parent.parent / "README.md").read_text(encoding="utf-8")
TICKED = re.compile(r"`([^`]+)`")


def num(x: float) -> str:
    """A number as the README writes it: 1e-8, 1e-2, 2.5e-4, 1e6, 0.1, 50."""
    if x != 0 and (abs(x) < 0.1 or abs(x) >= 1e5):
        mantissa, exponent = f"{x:e}".split("e")
        return f"{mantissa.rstrip('0').rstrip('.')}e{int(exponent)}"
    return f"{x:g}"


def table(header: str) -> list[list[str]]:
    """The body rows of the Markdown table whose header line is ``header``, as cells."""
    lines = README.splitlines()
    start = lines.index(header) + 2  # the header and its |---| line
    rows = []
    for line in lines[start:]:
        if not line.startswith("|"):
            break
        rows.append([c.strip() for c in line.strip().strip("|").split("|")])
    return rows


# ------------------------------------------------------------------ scenario keys (schema)
def schema() -> dict[str, tuple[str, Any]]:
    """Every scenario key path -> (unit, default), from the dataclasses and their checks."""
    out = {}
    for table_name, cls in sc._TABLES.items():
        for f in fields(cls):
            check = f.metadata["check"]
            if isinstance(check, sc._Num):
                unit = check.unit
            elif isinstance(check, sc._Gain3):
                unit = check.each.unit
            elif isinstance(check, sc._Vec):
                unit = check.unit
            elif isinstance(check, sc._Steps):  # a list of records: its fields' units
                unit = ", ".join(g.metadata["check"].unit for g in fields(check.item))
            else:  # strings, booleans, tables: no unit
                unit = ""
            default = f.default_factory() if f.default is MISSING else f.default
            out[f"{table_name}.{f.name}"] = (unit, default)
    return out


def readme_keys() -> dict[str, tuple[str, str]]:
    """README key path -> (unit, default cell); a row naming two keys gives each its unit."""
    out = {}
    for key_cell, unit_cell, default_cell, _ in table("| key | unit | default | meaning |"):
        keys = TICKED.findall(key_cell)
        units = [u.strip() for u in unit_cell.split(",")] if unit_cell else [""]
        if len(units) != len(keys) or len(keys) == 1:
            units = [unit_cell] * len(keys)
        for key, unit in zip(keys, units, strict=True):
            out[key] = (unit, default_cell)
    return out


def default_matches(cell: str, default: Any) -> bool:
    """Whether a README default cell states the schema default."""
    text = cell.strip().strip("`")
    if default is None:
        return text == "unset"
    if isinstance(default, bool):
        return text == ("true" if default else "false")
    if isinstance(default, str):
        return text == f'"{default}"' or (default == "" and text == "file stem")
    if isinstance(default, dict):
        return text == "{}" and not default
    if isinstance(default, tuple) and not default:
        return text == "[]"
    if isinstance(default, tuple) and all(x == 0 for x in default):
        return text == "zeros"
    if isinstance(default, tuple) and text.startswith("["):  # written as a TOML list
        try:
            listed = tomllib.loads(f"v = {text}")["v"]
        except tomllib.TOMLDecodeError:
            return False
        return [float(x) for x in listed] == [float(x) for x in default]
    values = set(default) if isinstance(default, tuple) else {default}
    if len(values) != 1:
        return False  # a per-axis default the README would have to list
    number = re.match(r"[-+0-9.e]+", text)
    return number is not None and math.isclose(float(number.group()), float(values.pop()))


def test_every_schema_key_has_a_readme_row_with_its_unit_and_default() -> None:
    documented, keys = readme_keys(), schema()
    missing = sorted(set(keys) - set(documented))
    assert not missing, f"scenario keys without a README row: {missing}"
    stale = sorted(set(documented) - set(keys))
    assert not stale, f"README rows for keys the schema does not have: {stale}"
    wrong_unit = {k: (documented[k][0], keys[k][0]) for k in keys if documented[k][0] != keys[k][0]}
    assert not wrong_unit, f"README unit != schema unit (README, schema): {wrong_unit}"
    wrong_default = {
        k: (documented[k][1], keys[k][1])
        for k in keys
        if not default_matches(documented[k][1], keys[k][1])
    }
    assert not wrong_default, f"README default != schema default (README, schema): {wrong_default}"


def test_the_schema_check_itself_catches_a_wrong_default() -> None:
    assert default_matches("1e4", 1.0e4) and not default_matches("1e5", 1.0e4)
    assert default_matches("0 (off)", 0.0) and default_matches('`"RK4"`', "RK4")
    assert not default_matches("zeros", (0.0, 1.0)) and not default_matches("true", False)
    assert default_matches("[0, 0, 1]", (0.0, 0.0, 1.0))
    assert not default_matches("[0, 1, 0]", (0.0, 0.0, 1.0))


def test_bounds_the_readme_quotes() -> None:
    assert f"`scenario.MAX_STEPS` = {sc.MAX_STEPS} physics steps" in README
    rate = next(f for f in fields(sc.ControllerConfig) if f.name == "rate_hz").metadata["check"]
    assert f"`controller.rate_hz` lies in [{num(rate.lo)}, {num(rate.hi)}]" in README


# ------------------------------------------------------------------- verdicts, tolerances
def test_verdict_table_names_every_verdict_and_quotes_its_tolerances() -> None:
    rows = {TICKED.findall(r[0])[0]: r[1] for r in table("| verdict | when |")}
    assert set(rows) == set(verdict.VERDICTS)
    assert f"min eigenvalue <= {num(verdict.PD_REL_TOL)} x max" in rows["indefinite"]
    tol = verdict.AUDIT_REL_TOL
    first_order = {tol["Euler"], tol["implicitfast"]}
    assert len(first_order) == 1
    assert (
        f"> {num(tol['RK4'])} for RK4, > {num(first_order.pop())} for Euler and implicitfast"
        in (rows["inconclusive"])
    )
    assert f"joint speed > {num(QVEL_RUNAWAY)} rad/s" in rows["diverged"]
    speed, rot = verdict.CONVERGED_SPEED
    assert (
        f"(< {num(speed)} m/s, {num(rot)} rad/s) and within {num(verdict.CONVERGED_POSITION)} m"
        in README
    )


# ------------------------------------------------------------------------------ topics
def _topic_fields(cell: str) -> list[tuple[str, int | None]]:
    """(name, width or None) of each backticked field in a topic row's content cell, at its
    first mention (a later mention inside another field's description is not a field)."""
    out: dict[str, int | None] = {}
    for m in re.finditer(r"`([A-Za-z_0-9]+)`( \((\d+)\b)?", cell):
        out.setdefault(m.group(1), int(m.group(3)) if m.group(3) else None)
    return list(out.items())


@pytest.mark.parametrize(
    ("topic", "layout"), [("/monitor", MONITOR_FIELDS), ("/control", CONTROL_FIELDS)]
)
def test_topic_table_lists_the_recorded_layout(topic: str, layout: tuple) -> None:
    cell = next(r[2] for r in table("| topic | schema | content |") if r[0] == f"`{topic}`")
    listed = _topic_fields(cell)
    assert [name for name, _ in listed] == [name for name, _ in layout]
    widths = dict(layout)
    for i, (name, width) in enumerate(listed):
        if width is not None:
            assert width == widths[name], name
        else:  # no width given: a scalar, or the width stated by the next name of its group
            nxt = next((w for _, w in listed[i + 1 :] if w is not None), None)
            assert widths[name] in (1, nxt), name


# ---------------------------------------------------------------------- summary, verdicts
def test_summary_table_names_every_summary_field() -> None:
    """Against the fields of real runs: a held load, and a carried one (`tracking` exists only
    when targets.path is set)."""
    held = dualarm_sim.run("pp_hold", ["run.duration=0.02"]).summary
    carried = dualarm_sim.run(
        "pp_transport", ["run.duration=0.02", "targets.path=[{t = 0.01, offset = [0, 0, 0.001]}]"]
    ).summary
    assert "tracking" in carried and "tracking" not in held
    fields = set(held) | set(carried)
    rows = table("| field | meaning |")
    named = {k for row in rows for k in TICKED.findall(row[0])}  # the rows' own fields
    mentioned = named | {k for row in rows for k in TICKED.findall(row[1])}  # and in a meaning
    missing = fields - mentioned
    assert not missing, f"summary fields the README's summary.json table omits: {missing}"
    assert named <= fields, f"README rows for fields a summary lacks: {named - fields}"


def test_quickstart_states_the_shipped_scenarios_expected_verdicts() -> None:
    expected: dict[str, set[str]] = {}
    for path in GOLDEN_DIR.glob("*.toml"):
        v = tomllib.loads(path.read_text())["metrics"]["verdict"]
        expected.setdefault(v, set()).add(path.stem)
    stated = {
        m.group(1): set(TICKED.findall(m.group(2)))
        for m in re.finditer(rf"^- ({'|'.join(verdict.VERDICTS)}): (.*)$", README, re.M)
    }
    assert stated == expected
    # the two meant to fail the certificate (realistic_sensor violated, sampled_delay consistent)
    assert sum(len(names) for v, names in expected.items() if v != "certified") == 2
