"""MJCF wiring and layout of the monitor sensor plugin (src/monitor_plugin.c).

`with_monitor_sensor` adds ``<sensor><plugin name="monitor" plugin="dualarm.monitor">``; the
plugin books the law plugin instance's own configuration (strategy, gains, ks, kr, sites,
load path, mode: src/law_config.h), so the only number it is given is ``p_G_home``.
`SensorLayout` says where each per-state quantity sits in that sensor's slice of
``sensordata`` (the order monitor_plugin.c writes): the one description of the row.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass

import mujoco
import numpy as np

MONITOR_PLUGIN = "dualarm.monitor"
SENSOR_NAME = "monitor"
SETPOINT_SIZE = 30  # law_core.h DL_SETPOINT_SIZE (native/mjcf.py SETPOINT_SIZE)

#: the audit's scalars, one number each, in the order monitor_plugin.c writes them; all but
#: ``energy_mujoco_spring``'s source are EnergyMonitor fields of the same name
AUDIT_SCALARS = (
    "V_kinetic", "kinetic_joint_space", "V_potential", "V_spring", "energy_mujoco_spring",
    "dVdt_predicted", "P_joint_damping", "P_injected", "P_follower_damping", "P_sampling",
    "P_saturation", "P_ref",
)  # fmt: skip


def with_monitor_sensor(xml: str, p_G_home: np.ndarray) -> str:
    """``xml`` (with the law plugin declared) plus the monitor sensor plugin; ``p_G_home``
    [m] (3,): the load's grasp position at home (LyapunovForm.p_G_home, PF's potential),
    written with repr() so every bit survives."""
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
    home = " ".join(repr(float(v)) for v in np.asarray(p_G_home, dtype=float).ravel())
    ET.SubElement(sensor, "config", key="p_G_home", value=home)
    ET.indent(root)
    return ET.tostring(root, encoding="unicode")


@dataclass(frozen=True)
class SensorLayout:
    """Slices of one state's monitor row (``dim`` numbers) inside ``sensordata`` (``adr``).

    Each field is a slice into the row. MuJoCo's quantities: qpos (nq), qvel (nv), p (6),
    R (18), p_G (3), R_G (9), J (12 nv), Mqd (nv), gravcomp (nv), energy (2), xipos (3 nbody),
    actuator_force (nu). The audit's, computed in C: sp (30, the law's segment setpoint),
    follow (1), xdot (12), F_s (6), W (12), tau_law (nv), the `AUDIT_SCALARS` (1 each),
    tau (nv, applied after clamping), saturated_joint (nv, 1 = clamped), speed (4: per arm
    linear [m/s], angular [rad/s]).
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
            ("sp", SETPOINT_SIZE), ("follow", 1), ("xdot", 12), ("F_s", 6), ("W", 12),
            ("tau_law", nv), *((name, 1) for name in AUDIT_SCALARS), ("tau", nv),
            ("saturated_joint", nv), ("speed", 4),
        )  # fmt: skip
        fields, o = {}, 0
        for name, width in widths:
            fields[name] = slice(o, o + width)
            o += width
        dim = int(model.sensor_dim[sid])
        if dim != o:
            raise ValueError(f"monitor sensor has {dim} numbers, expected {o}")
        return SensorLayout(adr=int(model.sensor_adr[sid]), dim=dim, fields=fields)

    @property
    def audit(self) -> slice:
        """The audit's part of the row (sp .. speed), contiguous."""
        return slice(self.fields["sp"].start, self.dim)
