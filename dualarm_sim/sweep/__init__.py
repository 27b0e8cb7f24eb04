"""Parameter sweeps: run one scenario over a grid of parameters, tabulate, map stability.

    from dualarm_sim.sweep import SweepSpec, plan_sweep, run_sweep, make_map

    plan = plan_sweep(SweepSpec("pf_hold", grids=("controller.kf=0.5:50:log10",
                                                  "model.ks=1e3:1e7:log9")))
    result = run_sweep(plan, out_dir)           # sweep.csv + sweep.json in result.sweep_dir
    make_map(result.sweep_dir, "controller.kf", "model.ks")

Modules: `grid` (``--grid`` syntax, factorial and seeded random points), `execute` (the
plan, per-point runs on local processes or a Dask cluster, the incremental, resumable
table), `maps` (stability-map PNGs), `command` (``dualarm sweep``). Importing this package is
cheap: MuJoCo, Dask and matplotlib are imported only when a sweep runs or a map is drawn
(`make_map` and `make_maps` load `maps` on first use).
"""

from typing import Any

from dualarm_sim.sweep.command import add_sweep_parser, cmd_sweep
from dualarm_sim.sweep.execute import (
    RESULT_COLUMNS,
    SweepPlan,
    SweepResult,
    SweepSpec,
    plan_sweep,
    read_table,
    run_point,
    run_sweep,
)
from dualarm_sim.sweep.grid import (
    GridAxis,
    GridError,
    Point,
    factorial_points,
    parse_grid,
    parse_grids,
    sample_points,
)

__all__ = [
    "RESULT_COLUMNS",
    "GridAxis",
    "GridError",
    "Point",
    "SweepPlan",
    "SweepResult",
    "SweepSpec",
    "add_sweep_parser",
    "cmd_sweep",
    "factorial_points",
    "make_map",
    "make_maps",
    "parse_grid",
    "parse_grids",
    "plan_sweep",
    "read_table",
    "run_point",
    "run_sweep",
    "sample_points",
]


def __getattr__(name: str) -> Any:
    """`make_map` / `make_maps` from `maps` (matplotlib), imported on first use."""
    if name in ("make_map", "make_maps"):
        from dualarm_sim.sweep import maps

        return getattr(maps, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
