"""The public Python API: run one scenario and get its results in memory.

    import dualarm_sim

    result = dualarm_sim.run("pf_hold", overrides=["controller.kf=5", "run.duration=2"])
    result.summary["verdict"], result.verdict.first_violation_s
    V = result.series.fields["V"]  # (n_steps + 1,) [J], one value per physics step

Nothing is written unless sinks are asked for: ``sinks=("mcap", "rerun")`` writes the run
directory (``out_dir``, default ``./logs/<scenario>/<UTC time>/``) with summary.json,
scenario.toml, model.xml and the named recordings, exactly as ``dualarm run`` does. Every
refusal raises a `DualArmError` (`ScenarioError` for a scenario) before anything is written.
"""

from __future__ import annotations

from collections.abc import Callable, Collection, Mapping, Sequence
from pathlib import Path
from typing import Any

import dualarm_sim.runner as runner
from dualarm_sim.errors import DualArmError
from dualarm_sim.runner import RunResult
from dualarm_sim.scenario import (
    Scenario,
    ScenarioError,
    apply_override,
    load_scenario,
    parse_override,
    scenario_from_dict,
    scenario_to_dict,
)

__all__ = ["SINKS", "DualArmError", "RunResult", "resolve_scenario", "run"]

#: Sink names `run` accepts: "files" (summary.json, scenario.toml, model.xml only), "mcap"
#: (run.mcap), "rerun" (run.rrd), "spawn" (a live Rerun viewer). Any of them makes a run
#: directory; "mcap", "rerun" and "spawn" imply "files".
SINKS = ("files", "mcap", "rerun", "spawn")

Overrides = Sequence[str] | Mapping[str, Any]


def _override_texts(overrides: Overrides) -> list[str]:
    """``--set`` style strings from a sequence of them or a ``{"model.ks": 2e4}`` mapping."""
    if isinstance(overrides, Mapping):
        import tomli_w

        # tomli_w writes each value as TOML, which parse_override reads back exactly
        return [
            f"{key}={tomli_w.dumps({'v': value}).partition('=')[2].strip()}"
            for key, value in overrides.items()
        ]
    if isinstance(overrides, str):
        raise ScenarioError("overrides", "overrides: give a list of 'key.path=value' strings")
    return list(overrides)


def with_overrides(scenario: Scenario, overrides: Sequence[str]) -> Scenario:
    """``scenario`` with ``--set`` style overrides ("model.ks=2e4") applied and re-validated."""
    raw = scenario_to_dict(scenario)
    for text in overrides:
        apply_override(raw, *parse_override(text))  # as load_scenario applies --set
    return scenario_from_dict(scenario.name, raw)


def resolve_scenario(scenario: Scenario | str | Path, overrides: Overrides = ()) -> Scenario:
    """A `Scenario` from itself, a shipped name ("pp_hold") or a .toml path, with overrides."""
    texts = _override_texts(overrides)
    if isinstance(scenario, Scenario):
        return with_overrides(scenario, texts) if texts else scenario
    if not isinstance(scenario, str | Path):
        raise ScenarioError(
            "scenario",
            f"scenario: give a Scenario, a shipped name or a .toml path, got {scenario!r}",
        )
    return load_scenario(scenario, texts)


def _recorder_factory(names: Collection[str]) -> Callable[[Any, Path | None], Any] | None:
    if not {"mcap", "rerun", "spawn"} & set(names):
        return None

    def sinks(setup: Any, run_dir: Path | None) -> Any:
        from dualarm_sim.sinks import make_recorder

        assert run_dir is not None  # sinks imply a run directory
        rerun = "save" if "rerun" in names else "spawn" if "spawn" in names else "off"
        return make_recorder(setup, run_dir, rerun=rerun, mcap="mcap" in names)

    return sinks


#: Most physics steps `run` keeps whole in memory (``keep_series=True``, ~1 kB per step).
KEEP_SERIES_MAX_STEPS = 2_000_000


def run(
    scenario: Scenario | str | Path,
    overrides: Overrides = (),
    *,
    sinks: Collection[str] = (),
    out_dir: str | Path | None = None,
    progress: Callable[[int, int], None] | None = None,
    keep_series: bool = True,
) -> RunResult:
    """Run one scenario to its end (or divergence) and return its results in memory.

    ``scenario``: a `Scenario`, a shipped name or a .toml path. ``overrides``: ``--set`` style
    strings (``["controller.kp=2000"]``) or a mapping ``{"controller.kp": 2000}``.
    ``sinks``: names from `SINKS`; empty (the default) writes nothing and the result's
    ``run_dir`` is None. ``out_dir``: the run directory when sinks are given.
    Returns a `RunResult`: ``summary`` (summary.json's dict), ``series`` (the monitor's
    per-step series), ``verdict``, ``monitor``, ``setup``, ``run_dir``.
    ``keep_series=False``: the monitor keeps a bounded window only (memory flat in run
    length; ``series`` is None), with the same summary and verdict; ``keep_series=True`` is
    refused above `KEEP_SERIES_MAX_STEPS` steps (DualArmError, before anything runs).
    Raises `ScenarioError` (a `DualArmError`) before anything is written for bad input.
    """
    if isinstance(sinks, str):
        sinks = (sinks,)
    unknown = [s for s in sinks if s not in SINKS]
    if unknown:
        raise DualArmError("sinks", f"sinks: unknown {unknown}; allowed: {', '.join(SINKS)}")
    if out_dir is not None and not sinks:
        raise DualArmError("out_dir", "out_dir: only with sinks (e.g. sinks=('files',))")
    resolved = resolve_scenario(scenario, overrides)
    steps = round(resolved.run.duration / resolved.model.timestep)
    if keep_series and steps > KEEP_SERIES_MAX_STEPS:
        raise DualArmError(
            "keep_series",
            f"keep_series: the whole series of {steps} physics steps (~1 kB each) is kept in "
            f"memory only up to {KEEP_SERIES_MAX_STEPS} steps; pass keep_series=False (the "
            "summary and verdict are the same, the series live in the MCAP with sinks)",
        )
    return runner.run(  # looked up at call time (tests may stand in for it)
        resolved,
        out_dir=Path(out_dir) if out_dir is not None else None,
        sinks=_recorder_factory(sinks),
        progress=progress,
        write_files=bool(sinks),
        keep_series=keep_series,
    )
