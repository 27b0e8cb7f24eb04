"""MJCF wiring of the compiled law: which config the plugin instance gets, which actuators.

`with_law_plugin` declares ``<extension><plugin plugin="dualarm.law"><instance name="law">``
with one ``<config key value>`` per parameter and turns each named ``<general>`` joint actuator
into ``<plugin instance="law" joint=...>`` (same name, class, joint and order, so actuator ids
and the arms' handles are unchanged). The plugin then writes those actuators' force; MuJoCo
adds the actuator-routed gravity compensation and clamps the total by actuatorfrcrange,
exactly as for the motors the Python callback drives. Numbers are written with repr(), so the
written model.xml carries every bit and compiles to the model that ran.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from collections.abc import Mapping, Sequence

import mujoco
import numpy as np

from dualarm_sim.controllers.base import Gains
from dualarm_sim.controllers.noise import MASK
from dualarm_sim.controllers.references import LoadPath, Setpoint
from dualarm_sim.controllers.sensing import SensorParams
from dualarm_sim.native.loader import PLUGIN_NAME

INSTANCE_NAME = "law"
SETPOINT_SIZE = 30  # p_1d (3), R_1d (9), p_2d (3), R_2d (9), F_d (6): law_core.h
#: plugin-state slice (from the instance's address) of an external follower wrench
EXTERNAL_WRENCH = slice(SETPOINT_SIZE, SETPOINT_SIZE + 6)
#: the plugin's configuration keys in its order (law_plugin.c kAttributes): MuJoCo stores an
#: instance's values in this order in ``plugin_attr``, one null-terminated string each
ATTRIBUTES = (
    "strategy", "kp", "kv", "kp_rot", "kv_rot", "kf", "follower_kv", "follower_kv_rot",
    "joint_power_injection", "ks", "kr", "leader_site", "follower_site", "grasp_site",
    "setpoint", "mode", "period_steps", "delay_steps", "sensor_std", "sensor_alpha",
    "sensor_delay", "seed", "follower_wrench", "path_times", "path_offsets", "path_angles",
    "path_axis", "path_centre",
)  # fmt: skip


def _fmt(values: object) -> str:
    return " ".join(repr(float(v)) for v in np.asarray(values, dtype=float).ravel())


def flat_setpoint(sp: Setpoint) -> np.ndarray:
    """A setpoint as the plugin stores it, (30,): p_1d, R_1d (row-major), p_2d, R_2d, F_d."""
    return np.concatenate([sp.p_1d, sp.R_1d.ravel(), sp.p_2d, sp.R_2d.ravel(), sp.F_d])


def law_config(
    strategy: str,
    gains: Gains,
    *,
    ks: float,
    kr: float,
    sites: tuple[str, str, str],
    setpoint: Setpoint,
    sampled: tuple[int, int] | None = None,
    sensor: SensorParams | None = None,
    external_follower: bool = False,
    path: LoadPath | None = None,
) -> dict[str, str]:
    """The plugin's configuration: strategy "pp" | "pf", gains (controllers/base.py Gains),
    sensor stiffnesses ks [N/m], kr [N m/rad], site names (leader tool, follower tool, load
    grasp) and the setpoint it starts from (and returns to on every reset).

    ``sampled``: (period_steps, delay_steps) of a digital controller (None: continuous);
    ``sensor``: its sensor chain (controllers/sensing.py), None or inactive = the true wrench.
    ``external_follower``: the follower's wrench W_2 is read from the plugin state (6 numbers
    after the setpoint, `EXTERNAL_WRENCH`), written from outside (DualArmEnv's policy).
    ``path``: the load path (targets.path) the plugin carries the setpoint along, at each
    forward pass's time (law_path.h); None: the setpoint is taken as written.
    """
    digital: dict[str, str] = {}
    if sampled is not None:
        digital = {
            "mode": "sampled",
            "period_steps": str(int(sampled[0])),
            "delay_steps": str(int(sampled[1])),
        }
        if sensor is not None and sensor.active:
            digital |= {
                "sensor_std": _fmt(sensor.std),
                "sensor_alpha": _fmt(sensor.alpha),
                "sensor_delay": str(int(sensor.delay_samples)),
                "seed": str(sensor.seed & MASK),
            }
    if external_follower:
        digital["follower_wrench"] = "external"
    if path is not None:
        digital |= {
            "path_times": _fmt(path.times),
            "path_offsets": _fmt(path.offsets),
            "path_angles": _fmt(path.angles),
            "path_axis": _fmt(path.axis),
            "path_centre": _fmt(path.centre),
        }
    return {
        "strategy": strategy,
        "kp": _fmt(gains.kp),
        "kv": _fmt(gains.kv),
        "kp_rot": _fmt(gains.kp_rot),
        "kv_rot": _fmt(gains.kv_rot),
        "kf": _fmt(gains.kf),
        "follower_kv": _fmt(gains.follower_kv),
        "follower_kv_rot": _fmt(gains.follower_kv_rot),
        "joint_power_injection": _fmt(gains.joint_power_injection),
        "ks": _fmt(ks),
        "kr": _fmt(kr),
        "leader_site": sites[0],
        "follower_site": sites[1],
        "grasp_site": sites[2],
        "setpoint": _fmt(flat_setpoint(setpoint)),
        **digital,
    }


def instance_config(model: mujoco.MjModel, instance: int) -> dict[str, str]:
    """The configuration values of a law-plugin instance as compiled into ``model`` (MuJoCo
    stores them in `ATTRIBUTES` order, unset ones as empty strings)."""
    raw = model.plugin_attr[model.plugin_attradr[instance] :].tobytes()
    values = raw.split(b"\0")[: len(ATTRIBUTES)]
    return {k: v.decode() for k, v in zip(ATTRIBUTES, values, strict=True)}


def with_law_plugin(xml: str, config: Mapping[str, str], actuators: Sequence[str]) -> str:
    """``xml`` with the law plugin declared (``config``) and driving the named actuators.

    Raises ValueError naming an actuator that is not a ``<general>`` joint actuator of xml.
    """
    root = ET.fromstring(xml)
    extension = root.find("extension")
    if extension is None:
        extension = ET.Element("extension")
        root.insert(1, extension)  # after <compiler>: declared before anything uses it
    plugin = ET.SubElement(extension, "plugin", plugin=PLUGIN_NAME)
    instance = ET.SubElement(plugin, "instance", name=INSTANCE_NAME)
    for key, value in config.items():
        ET.SubElement(instance, "config", key=key, value=value)
    section = root.find("actuator")
    wanted = set(actuators)
    found: set[str] = set()
    if section is not None:
        for element in section:
            name = element.get("name", "")
            if name not in wanted:
                continue
            if element.tag != "general" or element.get("joint") is None:
                raise ValueError(f"actuator {name!r} is not a joint <general> actuator")
            attrib = {k: v for k, v in element.attrib.items() if k in ("name", "class", "joint")}
            element.clear()
            element.tag = "plugin"
            element.attrib.update(attrib)
            element.set("instance", INSTANCE_NAME)
            found.add(name)
    missing = sorted(wanted - found)
    if missing:
        raise ValueError(f"no such actuator(s) in the model: {', '.join(missing)}")
    ET.indent(root)
    return ET.tostring(root, encoding="unicode")
