"""MJCF wiring and layout of the monitor sensor plugin (src/monitor_plugin.c).

`with_monitor_sensor` adds ``<sensor><plugin name="monitor" plugin="dualarm.monitor">`` with
the three site names; `SensorLayout` says where each per-state quantity sits in that sensor's
slice of ``sensordata`` (the order monitor_plugin.c writes).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass

import mujoco

MONITOR_PLUGIN = "dualarm.monitor"
SENSOR_NAME = "monitor"


def with_monitor_sensor(xml: str, sites: tuple[str, str, str]) -> str:
    """``xml`` with the monitor sensor plugin reading the leader tool, follower tool and load
    grasp sites (names)."""
    root = ET.fromstring(xml)
    extension = root.find("extension")
    if extension is None:
        extension = ET.Element("extension")
        root.insert(1, extension)
    ET.SubElement(extension, "plugin", plugin=MONITOR_PLUGIN)
    section = root.find("sensor")
    if section is None:
        section = ET.SubElement(root, "sensor")
    sensor = ET.SubElement(section, "plugin", name=SENSOR_NAME, plugin=MONITOR_PLUGIN)
    for key, value in zip(("leader_site", "follower_site", "grasp_site"), sites, strict=True):
        ET.SubElement(sensor, "config", key=key, value=value)
    ET.indent(root)
    return ET.tostring(root, encoding="unicode")


@dataclass(frozen=True)
class SensorLayout:
    """Slices of one state's monitor row (``dim`` numbers) inside ``sensordata`` (``adr``).

    Each field is a slice into the row: qpos (nq), qvel (nv), p (6), R (18), p_G (3), R_G (9),
    J (12 nv), Mqd (nv), gravcomp (nv), energy (2), xipos (3 nbody), actuator_force (nu).
    """

    adr: int
    dim: int
    fields: dict[str, slice]

    @staticmethod
    def of(model: mujoco.MjModel) -> SensorLayout | None:
        """The layout in ``model``, or None if it has no monitor sensor."""
        sid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SENSOR, SENSOR_NAME)
        if sid < 0:
            return None
        nq, nv, nb, nu = model.nq, model.nv, model.nbody, model.nu
        widths = (
            ("qpos", nq), ("qvel", nv), ("p", 6), ("R", 18), ("p_G", 3), ("R_G", 9),
            ("J", 12 * nv), ("Mqd", nv), ("gravcomp", nv), ("energy", 2), ("xipos", 3 * nb),
            ("actuator_force", nu),
        )  # fmt: skip
        fields, o = {}, 0
        for name, width in widths:
            fields[name] = slice(o, o + width)
            o += width
        dim = int(model.sensor_dim[sid])
        if dim != o:
            raise ValueError(f"monitor sensor has {dim} numbers, expected {o}")
        return SensorLayout(adr=int(model.sensor_adr[sid]), dim=dim, fields=fields)
