"""Rerun entity naming, series names with units and colours, and the default blueprint.

Entity paths: per-step field ``/monitor`` . ``V`` -> ``monitor/V``; a 6-wide field whose halves
have different units is split in two entities, ``control/pose_error_leader/position`` [m] and
``.../rotation`` [rad] (``wrench_*`` and ``sensor_wrench_seen``: ``/force`` [N], ``/torque``
[N m]), so that no plot mixes units. Body ``leader/base`` -> ``world/leader\\/base`` (a body
name is one escaped path part, so MuJoCo's ``/`` prefixes do not create a transform
hierarchy); geom ``g`` of that body -> ``world/leader\\/base/g``; geoms fixed in the world ->
``world/static_geoms/<geom>``. Derived, for looking at: ``markers/setpoint_jump`` (V just after
a setpoint step), ``markers/dVdt_positive`` (audited steps with dV/dt - P_ref >
`POSITIVE_DVDT_W`: the verdict's sign test, passivity from the reference port while targets
move),
``markers/residual_audited`` (the residual at audited steps only: the samples the audit
judges; the excluded ones, e.g. at setpoint jumps, would set the scale), ``markers/V_end``
(V's final value as a line across the run, sent at the end: the value V settles to; PF's V
ends negative and is not redefined),
``events`` (a text log of setpoint steps), ``world/axes``, ``world/sensor_force`` (arrow).

The blueprint: the 3D scene (framed on the arms) beside tabs of large plots: energy (V,
dV/dt with every booked power term, residual), force (true vs seen by the law, force and
torque apart), tracking (position, rotation errors), joints (torques, speeds), run (metadata,
status, events). Every view's name carries its unit; every series has a name with its unit
and an explicit colour.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from .header import RunHeader

WORLD_ENTITY = "world"
STATIC_GEOMS_ENTITY = f"{WORLD_ENTITY}/static_geoms"
AXES_ENTITY = f"{WORLD_ENTITY}/axes"
FORCE_ARROW_ENTITY = f"{WORLD_ENTITY}/sensor_force"
SETPOINT_MARKERS = "markers/setpoint_jump"
POSITIVE_MARKERS = "markers/dVdt_positive"
AUDITED_RESIDUAL = "markers/residual_audited"
V_END = "markers/V_end"
EVENTS_ENTITY = "events"
TIMELINE = "sim_time"
"""Duration timeline of simulation time."""

FORCE_ARROW_M_PER_N = 0.02  # [m/N] 5 N of sensed force is drawn 10 cm long
WORLD_AXES_M = 0.2  # [m] length of the world-axes arrows
POSITIVE_DVDT_W = 1e-9  # [W] the verdict's absolute floor; the verdict adds a relative term
SENSOR_BODY = "follower/sensor"  # the arrow starts at this body's origin
ARM_LABELS = (
    ("leader", "leader/shoulder_link", (90, 160, 255)),
    ("follower", "follower/shoulder_link", (255, 150, 60)),
)
"""(label, body, colour): drawn ARM_LABEL_HEIGHT_M above the body's origin (the shoulder link
turns about the vertical only, so the label stays above the arm's base)."""
ARM_LABEL_HEIGHT_M = 0.35  # [m] above the shoulder, clear of the world axes' labels

Rgb = tuple[int, int, int]
XYZ_COLOURS: tuple[Rgb, Rgb, Rgb] = ((235, 80, 80), (90, 200, 90), (90, 150, 255))
"""x red, y green, z blue: as the world axes."""
PALE_XYZ_COLOURS: tuple[Rgb, Rgb, Rgb] = ((255, 170, 170), (170, 240, 170), (170, 200, 255))
"""Paler x, y, z: what the law saw beside the true values; the follower beside the leader."""
JOINT_COLOURS: tuple[Rgb, ...] = (
    (31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
    (140, 86, 75), (174, 199, 232), (255, 187, 120), (152, 223, 138), (255, 152, 150),
    (197, 176, 213), (196, 156, 148),
)  # fmt: skip
SCALAR_COLOURS: dict[str, Rgb] = {
    "V": (90, 160, 255),
    "V_kinetic": (255, 150, 60),
    "V_potential": (100, 200, 100),
    "dVdt": (240, 240, 240),
    "dVdt_predicted": (230, 80, 200),
    "dKdt": (150, 150, 150),
    "P_joint_damping": (196, 156, 148),
    "P_saturation": (23, 190, 207),
    "P_follower_damping": (188, 189, 34),
    "P_injected": (197, 176, 213),
    "P_sampling": (255, 127, 14),
    "P_setpoint": (214, 39, 40),
    "P_ref": (44, 160, 44),
    "P_constraint": (140, 86, 75),
    "P_known": (174, 199, 232),
    "residual": (255, 221, 87),
    "audited": (150, 150, 150),
    "internal_force": (240, 240, 240),
}
FALLBACK_COLOURS: tuple[Rgb, ...] = JOINT_COLOURS

UNITS: dict[str, str] = {
    "V": "J", "V_kinetic": "J", "V_potential": "J", "dVdt": "W", "dVdt_predicted": "W",
    "dKdt": "W", "P_joint_damping": "W", "P_saturation": "W", "P_follower_damping": "W",
    "P_injected": "W", "P_sampling": "W", "P_setpoint": "W", "P_known": "W", "residual": "W",
    "P_ref": "W", "P_constraint": "W",
    "audited": "0/1", "energy_mujoco_kinetic": "J", "energy_mujoco_spring": "J", "V_spring": "J",
    "kinetic_joint_space": "J", "sensor_force": "N", "sensor_torque": "N m",
    "internal_force": "N", "qpos": "rad", "qvel": "rad/s", "tau": "N m", "saturated": "0/1",
}  # fmt: skip
"""Unit of each known per-step field (`SPLIT_FIELDS` have one per half)."""
SPLIT_FIELDS: dict[str, tuple[tuple[str, str], tuple[str, str]]] = {
    "pose_error_leader": (("position", "m"), ("rotation", "rad")),
    "pose_error_follower": (("position", "m"), ("rotation", "rad")),
    "wrench_leader": (("force", "N"), ("torque", "N m")),
    "wrench_follower": (("force", "N"), ("torque", "N m")),
    "sensor_wrench_seen": (("force", "N"), ("torque", "N m")),
}
"""6-wide fields drawn as two 3-wide entities: (part name, unit) of columns 0:3 and 3:6."""


@dataclass(frozen=True)
class SeriesPart:
    """One Rerun entity of a per-step field: the columns it takes (relative to the field's
    first column), its series names (with units) and colours."""

    entity: str
    columns: slice
    names: tuple[str, ...]
    colors: tuple[Rgb, ...]


def field_entity(topic: str, field: str) -> str:
    """Entity path of a per-step field: ``("/monitor", "V")`` -> ``monitor/V``."""
    return f"{topic.strip('/')}/{field}"


def body_entity(body: str) -> str:
    """Entity path of a body frame under the world."""
    return f"{WORLD_ENTITY}/{rr.escape_entity_path_part(body)}"


def series_names(field: str, width: int) -> list[str]:
    """Plain names of a field's series without units: ``V`` or ``f[0]``, ``f[1]``, ..."""
    return [field] if width == 1 else [f"{field}[{i}]" for i in range(width)]


def _vector_names(label: str, width: int, unit: str | None) -> tuple[str, ...]:
    suffix = f" [{unit}]" if unit else ""
    if width == 3:
        return tuple(f"{label} {a}{suffix}" for a in "xyz")
    if width == 12:  # two arms of six joints (qpos, qvel, tau, saturated)
        return tuple(f"{label} {arm} j{i + 1}{suffix}" for arm in ("leader", "follower")
                     for i in range(6))  # fmt: skip
    if width == 1:
        return (f"{label}{suffix}",)
    return tuple(f"{label}[{i}]{suffix}" for i in range(width))


def field_parts(field: str, width: int, *, index: int = 0) -> tuple[SeriesPart, ...]:
    """The entities a field of a topic is drawn as (the topic is added by `topic_parts`).

    `index` (the field's position in its topic) picks a fallback colour for unknown fields.
    """
    seen = field == "sensor_wrench_seen"
    colors: tuple[Rgb, ...]
    if field in SPLIT_FIELDS and width == 6:
        out = []
        for k, (part, part_unit) in enumerate(SPLIT_FIELDS[field]):
            colors = PALE_XYZ_COLOURS if seen or field.endswith("_follower") else XYZ_COLOURS
            label = (
                f"seen by the law {part}" if seen else f"{field.removeprefix('pose_error_')} {part}"
            )
            out.append(SeriesPart(f"{field}/{part}", slice(3 * k, 3 * k + 3),
                                  _vector_names(label, 3, part_unit), colors))  # fmt: skip
        return tuple(out)
    unit = UNITS.get(field)
    if width == 3:
        colors = XYZ_COLOURS
    elif width == 12:
        colors = JOINT_COLOURS
    elif width == 1:
        colors = (SCALAR_COLOURS.get(field, FALLBACK_COLOURS[index % len(FALLBACK_COLOURS)]),)
    else:
        colors = tuple(FALLBACK_COLOURS[i % len(FALLBACK_COLOURS)] for i in range(width))
    return (SeriesPart(field, slice(0, width), _vector_names(field, width, unit), colors),)


def topic_parts(header: RunHeader) -> list[tuple[str, SeriesPart, slice]]:
    """Every entity of every per-step field: (topic, part with its full entity path, the
    part's column slice into the topic's row)."""
    out = []
    for topic, layout in header.topics.items():
        start = 0
        for index, (name, width) in enumerate(layout):
            for part in field_parts(name, width, index=index):
                entity = field_entity(topic, part.entity)
                cols = slice(start + part.columns.start, start + part.columns.stop)
                out.append((topic, SeriesPart(entity, part.columns, part.names, part.colors), cols))
            start += width
    return out


BOOKED_TERMS = (
    "P_joint_damping", "P_saturation", "P_follower_damping", "P_injected", "P_sampling",
    "P_ref", "P_constraint",
)  # fmt: skip


@dataclass(frozen=True)
class PlotSpec:
    """One time-series view: its name (with the unit), the entities it may show (shown if at
    least one exists) and the legend corner (where the curves usually are not: decays end
    low on the right, so the legend goes top right; dV/dt <= 0 rises to 0, so bottom right)."""

    name: str
    entities: tuple[str, ...]
    corner: str = "RightTop"


PLOT_TABS: tuple[tuple[str, tuple[PlotSpec, ...]], ...] = (
    (
        "energy",
        (
            PlotSpec("V [J] (grey: its final value; diamonds: setpoint jumps)",
                     ("monitor/V", "monitor/V_kinetic", "monitor/V_potential", V_END,
                      SETPOINT_MARKERS)),
            PlotSpec("power [W]: dV/dt measured vs predicted + booked terms "
                     f"(crosses: audited dV/dt - P_ref > {POSITIVE_DVDT_W:g} W)",
                     ("monitor/dVdt", "monitor/dVdt_predicted",
                      *(f"monitor/{t}" for t in BOOKED_TERMS), POSITIVE_MARKERS), "RightBottom"),
            PlotSpec("power-balance residual [W], audited steps only", (AUDITED_RESIDUAL,)),
        ),
    ),
    (
        "force",
        (
            PlotSpec("sensor force [N]: true (F_s), seen by the law, internal",
                     ("control/sensor_force", "control/sensor_wrench_seen/force",
                      "control/internal_force")),
            PlotSpec("sensor torque [N m]: true, seen by the law",
                     ("control/sensor_torque", "control/sensor_wrench_seen/torque")),
        ),
    ),
    (
        "tracking",
        (
            PlotSpec("tool position errors [m]",
                     tuple(f"control/pose_error_{a}/position" for a in ("leader", "follower"))),
            PlotSpec("tool rotation errors [rad]",
                     tuple(f"control/pose_error_{a}/rotation" for a in ("leader", "follower"))),
        ),
    ),
    (
        "joints",
        (
            PlotSpec("joint torques [N m] (incl. gravity compensation)", ("control/tau",)),
            PlotSpec("joint speeds [rad/s]", ("control/qvel",)),
        ),
    ),
)  # fmt: skip
SCENE_VIEW = "scene: leader (blue label), follower (orange), sensor force arrow, world axes"
LEGEND_MAX_SERIES = 9  # more series than this: legend hidden (names show on hover)


DERIVED_FROM: dict[str, tuple[str, ...]] = {
    SETPOINT_MARKERS: ("V", "P_setpoint"),
    V_END: ("V",),
    POSITIVE_MARKERS: ("dVdt", "audited"),
    AUDITED_RESIDUAL: ("residual", "audited"),
}
"""Derived series and the /monitor fields they are computed from."""


def derived_entities(header: RunHeader) -> set[str]:
    """The derived marker series this header's /monitor fields allow."""
    fields = {name for name, _ in header.topics.get("/monitor", ())}
    return {e for e, need in DERIVED_FROM.items() if set(need) <= fields}


def scene_frame(header: RunHeader) -> tuple[np.ndarray, np.ndarray]:
    """Camera (look target, eye position) [m] framing the bodies at the model's first keyframe
    (or qpos0): the centre of the recorded bodies, seen from -y and above."""
    from .geometry import load_model

    model = load_model(header)
    data = mujoco.MjData(model)
    if model.nkey:
        mujoco.mj_resetDataKeyframe(model, data, 0)
    mujoco.mj_kinematics(model, data)
    ids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, b) for b in header.body_names]
    pos = data.xpos[[i for i in ids if i >= 0]] if ids else np.zeros((1, 3))
    lo, hi = pos.min(axis=0), pos.max(axis=0)
    target = (lo + hi) / 2
    extent = max(float(np.max(hi - lo)), 0.3)
    eye = target + np.array([0.15, -1.5, 0.9]) * extent
    return target, eye


def _n_series(header: RunHeader, contents: list[str]) -> int:
    widths = {p.entity: len(p.names) for _, p, _ in topic_parts(header)}
    return sum(widths.get(c, 1) for c in contents)


def build_blueprint(header: RunHeader) -> rrb.Blueprint:
    """3D view of the two arms and the load beside tabs of plots, on the ``sim_time`` axis."""
    available = {p.entity for _, p, _ in topic_parts(header)} | derived_entities(header)
    tabs: list[rrb.Container] = []
    for tab, views in PLOT_TABS:
        plots: list[rrb.View] = []
        for spec in views:
            contents = [e for e in spec.entities if e in available]
            if not contents:
                continue
            legend = rrb.PlotLegend(
                corner=getattr(rrb.Corner2D, spec.corner),
                visible=_n_series(header, contents) <= LEGEND_MAX_SERIES,
            )
            plots.append(
                rrb.TimeSeriesView(
                    name=spec.name, origin="/", contents=contents, plot_legend=legend
                )
            )
        if plots:
            tabs.append(rrb.Vertical(*plots, name=tab))
    tabs.append(
        rrb.Vertical(
            rrb.TextDocumentView(name="run metadata", origin="run/metadata"),
            rrb.TextDocumentView(name="run status", origin="run/status"),
            rrb.TextLogView(name="events", origin=EVENTS_ENTITY),
            row_shares=[4, 1, 2],
            name="run",
        )
    )
    target, eye = scene_frame(header)
    scene = rrb.Spatial3DView(
        name=SCENE_VIEW,
        origin=WORLD_ENTITY,
        eye_controls=rrb.EyeControls3D(position=eye, look_target=target, eye_up=[0, 0, 1]),
    )
    root = rrb.Horizontal(scene, rrb.Tabs(*tabs, active_tab=0), column_shares=[2, 3])
    return rrb.Blueprint(
        root,
        rrb.TimePanel(timeline=TIMELINE, state="collapsed"),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
    )
