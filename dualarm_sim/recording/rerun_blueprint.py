"""Rerun entity naming and the default blueprint (3D scene beside the plots that tell the story).

Entity paths: per-step field ``/monitor`` . ``V`` -> ``monitor/V``; body ``leader/base`` ->
``world/leader\\/base`` (a body name is one escaped path part, so MuJoCo's ``/`` prefixes do not
create a transform hierarchy); geom ``g`` of that body -> ``world/leader\\/base/g``; geoms fixed
in the world -> ``world/static_geoms/<geom>``.
"""

from __future__ import annotations

import rerun as rr
import rerun.blueprint as rrb

from .header import RunHeader

WORLD_ENTITY = "world"
STATIC_GEOMS_ENTITY = f"{WORLD_ENTITY}/static_geoms"
TIMELINE = "sim_time"
"""Duration timeline of simulation time."""

# (view title, [(topic, field), ...]); a view is shown if at least one of its fields exists.
STORY_PLOTS: tuple[tuple[str, tuple[tuple[str, str], ...]], ...] = (
    ("V", (("/monitor", "V"),)),
    ("dV/dt measured vs predicted", (("/monitor", "dVdt"), ("/monitor", "dVdt_predicted"))),
    ("power-balance residual", (("/monitor", "residual"),)),
    (
        "sensor force / torque, internal force",
        (
            ("/control", "sensor_force"),
            ("/control", "sensor_torque"),
            ("/control", "internal_force"),
        ),
    ),
    ("pose errors", (("/control", "pose_error_leader"), ("/control", "pose_error_follower"))),
    ("joint torques", (("/control", "tau"),)),
)


def field_entity(topic: str, field: str) -> str:
    """Entity path of a per-step field: ``("/monitor", "V")`` -> ``monitor/V``."""
    return f"{topic.strip('/')}/{field}"


def body_entity(body: str) -> str:
    """Entity path of a body frame under the world."""
    return f"{WORLD_ENTITY}/{rr.escape_entity_path_part(body)}"


def series_names(field: str, width: int) -> list[str]:
    """Legend names of a field's series: ``V`` or ``sensor_force[0]``, ``[1]``, ..."""
    return [field] if width == 1 else [f"{field}[{i}]" for i in range(width)]


def build_blueprint(header: RunHeader) -> rrb.Blueprint:
    """3D view of the two arms and the load beside the story plots, on the ``sim_time`` axis."""
    available = {(t, f) for t, layout in header.topics.items() for f, _ in layout}
    plots: list[rrb.View] = []
    for title, fields in STORY_PLOTS:
        present = [field_entity(t, f) for t, f in fields if (t, f) in available]
        if present:
            plots.append(rrb.TimeSeriesView(name=title, origin="/", contents=present))
    scene = rrb.Spatial3DView(name="scene", origin=WORLD_ENTITY)
    if plots:
        n_cols = 2 if len(plots) > 3 else 1
        root: rrb.Container = rrb.Horizontal(
            scene, rrb.Grid(*plots, grid_columns=n_cols), column_shares=[2, 3]
        )
    else:
        root = rrb.Horizontal(scene)
    return rrb.Blueprint(
        root,
        rrb.TimePanel(timeline=TIMELINE),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
    )
