"""Which backend runs a controller, and the compiled one's binding to a model and its data.

The compiled backend runs PP and PF (the shipped classes themselves, not subclasses, whose
``law`` may differ), continuous or sampled. The law runs inside mj_step as the actuator plugin
of src/law_plugin.c, with no Python callback; the Python controller object stays the reference
that the energy monitor evaluates. The setpoint lives in the plugin's state (``plugin_state``,
so mj_getState/mj_setState carry it); the plugin resets it to the configured initial setpoint
on every mj_resetData, and `CompiledStepper` rewrites the active one at step boundaries. In
sampled mode the digital controller (hold, delay queue, sensor chain, noise counter) is plugin
state too, with the semantics of controllers/execution.py and controllers/sensing.py.
A load path (targets.path) is configured into the plugin, which carries the written segment
setpoint along it at each forward pass's time, as the Python law does (law_path.h); a fixed
setpoint (`write_setpoint`, the monitor's scratch) switches that off in the data it is
written to (the plugin state's last number, ``follow``).
"""

from __future__ import annotations

import dataclasses
import sys
import weakref
from dataclasses import dataclass

import mujoco
import numpy as np

from dualarm_sim.controllers.base import Controller
from dualarm_sim.controllers.execution import control_callback, queue_length
from dualarm_sim.controllers.position_force import PositionForce
from dualarm_sim.controllers.position_position import PositionPosition
from dualarm_sim.controllers.references import Setpoint
from dualarm_sim.controllers.sensing import SensorParams
from dualarm_sim.native.loader import load_plugin
from dualarm_sim.native.mjcf import (
    EXTERNAL_WRENCH,
    INSTANCE_NAME,
    SETPOINT_SIZE,
    flat_setpoint,
    instance_config,
    law_config,
    with_law_plugin,
)
from dualarm_sim.native.monitor_mjcf import with_monitor_sensor
from dualarm_sim.scene import Scene

BACKENDS = ("auto", "compiled", "python")
#: controller classes with a compiled law, and the plugin's name for it
COMPILED_LAWS: dict[type[Controller], str] = {PositionPosition: "pp", PositionForce: "pf"}

_noticed: set[str] = set()


class BackendError(ValueError):
    """``backend = "compiled"`` was asked for and cannot be had; str() is one line."""


@dataclass(frozen=True)
class BackendChoice:
    """The backend a run uses ("compiled" | "python") and why, one line."""

    backend: str
    reason: str


def compiled_unavailable(controller_cls: type[Controller], mode: str) -> str | None:
    """Why the compiled backend cannot run this controller (in this mode), or None."""
    if controller_cls not in COMPILED_LAWS:
        return (
            f"controller {controller_cls.__name__} has no compiled law "
            "(third-party plugins run on the python backend)"
        )
    status = load_plugin()
    return None if status.loaded else status.reason


def choose_backend(requested: str, controller_cls: type[Controller], mode: str) -> BackendChoice:
    """Resolve ``controller.backend``; "auto" falls back to python with a one-line notice on
    stderr (once per process and reason) when the library itself is unavailable.

    Raises BackendError when "compiled" is requested and unavailable.
    """
    if requested == "python":
        return BackendChoice("python", 'controller.backend = "python"')
    why_not = compiled_unavailable(controller_cls, mode)
    if why_not is None:
        return BackendChoice("compiled", f"compiled law library loaded ({requested})")
    if requested == "compiled":
        raise BackendError(f'controller.backend: "compiled" is unavailable: {why_not}')
    if not load_plugin().loaded and why_not not in _noticed:
        _noticed.add(why_not)
        print(f"dualarm: controller.backend auto -> python: {why_not}", file=sys.stderr)
    return BackendChoice("python", f"auto: {why_not}")


def compiled_scene(
    scene: Scene,
    controller: Controller,
    setpoint: Setpoint,
    *,
    sampled: tuple[int, int] | None = None,
    sensor: SensorParams | None = None,
    external_follower: bool = False,
    monitor_sensor: bool = True,
    p_G_home: np.ndarray | None = None,
) -> Scene:
    """The scene with the arms' actuators driven by the law plugin configured for
    ``controller`` (its gains and class, its references' load path if any), starting from
    ``setpoint``; ``sampled`` = (period_steps, delay_steps) and ``sensor`` make it a digital
    controller (mjcf.law_config). ``monitor_sensor``: also the monitor's sensor plugin
    (monitor/in_step.py); False only to measure the law alone (benchmarks/bench_native.py).
    ``p_G_home`` [m] (3,): the load's home grasp position the monitor's V uses (PF; required
    with the monitor sensor, which books the law's own configuration, monitor_mjcf.py).

    Raises ValueError (one line, MuJoCo's compiler message) for a configuration the plugin
    refuses.
    """
    m = scene.model
    names = [m.actuator(int(i)).name for arm in scene.arms for i in arm.actuator_ids]
    sites = (
        m.site(scene.leader.tool_site).name,
        m.site(scene.follower.tool_site).name,
        m.site(scene.grasp_site).name,
    )
    config = law_config(
        COMPILED_LAWS[type(controller)],
        controller.gains,
        ks=scene.params.ks,
        kr=scene.params.kr,
        sites=sites,
        setpoint=setpoint,
        sampled=sampled,
        sensor=sensor,
        external_follower=external_follower,
        path=controller.references.path,
    )
    # the monitor's per-step quantities come from a sensor plugin beside the law (in_step.py)
    xml = with_law_plugin(scene.xml, config, names)
    if monitor_sensor:
        if p_G_home is None:
            raise ValueError("compiled_scene: the monitor sensor needs p_G_home")
        xml = with_monitor_sensor(xml, p_G_home)
    model = compile_model(xml)
    for arm in scene.arms:  # same elements in the same order: every handle still holds
        for i in arm.actuator_ids:
            if model.actuator(int(i)).name != m.actuator(int(i)).name:
                raise ValueError("the plugin MJCF reordered the actuators")
    return dataclasses.replace(scene, model=model, xml=xml)


def compile_model(xml: str) -> mujoco.MjModel:
    """Compile MJCF that may name the law plugin (loads the library first). ValueError with
    MuJoCo's message on one line if it does not compile."""
    load_plugin()
    try:
        # compiling with a Python control callback installed fails (build.setup_run)
        with control_callback(None):
            return mujoco.MjModel.from_xml_string(xml)
    except ValueError as err:
        raise ValueError(" ".join(str(err).split())) from None


#: model -> follow_index (the monitor asks at every step; parsing the config costs ~5 us)
_follow_cache: weakref.WeakKeyDictionary[mujoco.MjModel, dict[int, int | None]] = (
    weakref.WeakKeyDictionary()
)


def follow_index(model: mujoco.MjModel, instance: int) -> int | None:
    """Index in ``plugin_state`` of the instance's ``follow`` flag (its last number: 1 = carry
    the setpoint along the configured load path, 0 = take it as written), None without a
    path."""
    known = _follow_cache.setdefault(model, {})
    if instance not in known:
        has_path = bool(instance_config(model, instance)["path_times"])
        end = int(model.plugin_stateadr[instance] + model.plugin_statenum[instance])
        known[instance] = end - 1 if has_path else None
    return known[instance]


def write_setpoint(model: mujoco.MjModel, data: mujoco.MjData, setpoint: Setpoint) -> None:
    """Make ``setpoint`` the fixed one the compiled law acts on in ``data`` (its plugin state;
    a configured load path no longer moves it there, like ``Controller.follow_path = False``).

    A no-op for a model without the law plugin (the python backend reads the controller's
    own ``setpoint``), so tools that move the setpoint can call it on either backend.
    """
    instance = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_PLUGIN, INSTANCE_NAME)
    if instance >= 0:
        adr = int(model.plugin_stateadr[instance])
        data.plugin_state[adr : adr + SETPOINT_SIZE] = flat_setpoint(setpoint)
        follow = follow_index(model, instance)
        if follow is not None:
            data.plugin_state[follow] = 0.0


class CompiledStepper:
    """The compiled backend's stepper: the plugin computes the law inside mj_step
    (continuous: at every forward pass; sampled: it samples, holds and delays by itself).

    At step boundaries it writes the controller's active setpoint (``set_time``'s) into the
    plugin state when it changed, and at step 0 (a reset may have restored the initial one).
    ``mode`` is "continuous" or "sampled"; sampled steppers carry ``period_steps`` and
    ``delay_steps`` like SampledStepper. Step k must follow a reset (k = 0) or step k - 1,
    as in the runner: the plugin counts the steps since the reset itself, and samples in the
    first forward pass after a step (so an extra mj_forward of the live data between two steps
    would take the next step's sample there, at the same state).
    """

    def __init__(
        self,
        controller: Controller,
        model: mujoco.MjModel,
        *,
        sampled: tuple[int, int] | None = None,
        sensor: SensorParams | None = None,
    ) -> None:
        self.controller = controller
        self.mode = "continuous" if sampled is None else "sampled"
        self.period_steps, self.delay_steps = (1, 0) if sampled is None else sampled
        self.sensor_params = sensor if sensor is not None and sensor.active else None
        """The sensor chain the plugin was configured with (sampled), None = none."""
        instance = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_PLUGIN, INSTANCE_NAME)
        if instance < 0:
            raise ValueError(f"the model has no plugin instance {INSTANCE_NAME!r}")
        adr = int(model.plugin_stateadr[instance])
        self._state = slice(adr, adr + SETPOINT_SIZE)  # the setpoint leads the state
        end = adr + int(model.plugin_statenum[instance])
        if follow_index(model, instance) is not None:
            end -= 1  # the follow flag is last
        self._seen = slice(end - 6, end)  # sampled: the six numbers before it (law_plugin.c)
        self._follow = follow_index(model, instance)
        self._written: Setpoint | None = None
        self._bounds = (model.nv, adr, end)
        self._layout_cache: dict[str, int] | None = None
        # actuators the plugin drives (ctrl index) and the dof each writes (law_plugin.c)
        acts = [
            a
            for a in range(model.nu)
            if model.actuator_plugin[a] == instance
            and model.actuator_trntype[a] == mujoco.mjtTrn.mjTRN_JOINT
        ]
        self._acts = np.array(acts, dtype=int)
        self._dofs = np.array(
            [model.jnt_dofadr[model.actuator_trnid[a, 0]] for a in acts], dtype=int
        )

    @property
    def _layout(self) -> dict[str, int]:
        # computed when first needed, so a changed C layout fails the memory's users only
        if self.mode != "sampled":
            raise ValueError("only a sampled compiled stepper has a digital controller memory")
        if self._layout_cache is None:
            self._layout_cache = _sampled_layout(*self._bounds, self)
        return self._layout_cache

    def memory(self, data: mujoco.MjData) -> np.ndarray:
        """Sampled: the digital controller's memory read from the plugin state, the layout of
        `SampledStepper.memory` (controllers/execution.py), at a sample boundary after the
        first period; the plugin's torques are given as the ctrl vectors (nu,) its actuators
        stand for (other entries: ``data.ctrl``)."""
        o, st = self._layout, data.plugin_state
        P, D = self.period_steps, self.delay_steps
        head, count = int(st[o["qhead"]]), int(st[o["qcount"]])
        if count != D // P or st[o["flag"]] or int(st[o["k"]]) % P or not st[o["k"]]:
            raise ValueError("the memory is read at a sample boundary after the first period")
        width, nv = 1 + data.qvel.size, data.qvel.size
        held = [self._as_ctrl(data, st[o["held"] : o["held"] + nv])] if D % P else []
        slots = [o["queue"] + width * ((head + i) % o["nqueue"]) for i in range(count)]
        queued = [self._as_ctrl(data, st[a + 1 : a + width]) for a in slots]
        return np.concatenate([self._chain_state(st), *held, *queued])

    def set_memory(self, data: mujoco.MjData, k: int, memory: np.ndarray) -> None:
        """Make ``memory`` (layout of `memory`) the plugin's before step ``k`` (a positive
        multiple of period_steps): its step counter is set to k, this step not yet sampled."""
        o, st = self._layout, data.plugin_state
        P, D, nu, nv = self.period_steps, self.delay_steps, data.ctrl.size, data.qvel.size
        if k <= 0 or k % P:
            raise ValueError(f"k must be a positive multiple of {P}, got {k}")
        sp = self.sensor_params
        L, ns = queue_length(P, D), sp.state_dim if sp is not None else 0
        u = [memory[ns + a * nu : ns + (a + 1) * nu] for a in range(L)]
        st[o["k"]], st[o["flag"]] = k, 0.0
        if D % P:
            st[o["held"] + self._dofs] = u[0][self._acts]
            u = u[1:]
        n, width = len(u), 1 + nv
        st[o["qhead"]], st[o["qcount"]] = 0.0, n
        for a, ua in enumerate(u):
            slot = o["queue"] + width * a
            st[slot] = k - (n - a) * P + D  # due step of sample k - (n - a) P
            st[slot + 1 + self._dofs] = ua[self._acts]
        if sp is not None:
            d = sp.delay_samples
            lags = memory[:ns].reshape(6, max(d, 1))
            st[o["primed"]] = 1.0
            st[o["y"] : o["y"] + 6] = lags[:, 0]  # y[n-1]
            st[o["fhead"]] = 0.0
            for i in range(d):  # ring from its head: oldest first
                st[o["fifo"] + 6 * i : o["fifo"] + 6 * (i + 1)] = lags[:, d - 1 - i]

    def restart(self, data: mujoco.MjData) -> None:
        """Sampled: forget the digital controller's memory in ``data`` (as mj_resetData does,
        keeping the setpoint and any external wrench): its next forward pass samples as step
        0, from the state it is given, and primes the queue and the sensor chain with it."""
        if self.mode == "sampled":
            data.plugin_state[self._layout["k"] : self._seen.stop] = 0.0

    def _chain_state(self, st: np.ndarray) -> np.ndarray:
        if self.sensor_params is None:
            return np.zeros(0)
        o, d = self._layout, self.sensor_params.delay_samples
        if not d:
            return st[o["y"] : o["y"] + 6].copy()
        head = int(st[o["fhead"]])  # oldest sample of the ring
        newest_first = [(head - 1 - lag) % d for lag in range(d)]
        lags = [st[o["fifo"] + 6 * i : o["fifo"] + 6 * (i + 1)] for i in newest_first]
        return np.stack(lags, axis=1).reshape(-1)

    def _as_ctrl(self, data: mujoco.MjData, tau: np.ndarray) -> np.ndarray:
        u = data.ctrl.copy()
        u[self._acts] = tau[self._dofs]
        return u

    def seen(self, data: mujoco.MjData) -> np.ndarray:
        """Sampled mode: the wrench (6,) [N, N m] the law acted on at the latest sample (after
        the sensor chain), like `SampledStepper.seen`."""
        if self.mode != "sampled":
            raise ValueError("only a sampled compiled stepper holds a sampled wrench")
        return data.plugin_state[self._seen].copy()

    def write_setpoint(self, data: mujoco.MjData, setpoint: Setpoint) -> None:
        """Make ``setpoint`` (a segment's) the one the plugin acts on in ``data``, carried along
        the configured load path, if any, as the Python law carries its own."""
        data.plugin_state[self._state] = flat_setpoint(setpoint)
        if self._follow is not None:
            data.plugin_state[self._follow] = 1.0
        self._written = setpoint

    def write_follower_wrench(self, data: mujoco.MjData, W_2: np.ndarray) -> None:
        """The follower wrench (6,) [N, N m] of a plugin configured with an external one."""
        start = self._state.start
        data.plugin_state[start + EXTERNAL_WRENCH.start : start + EXTERNAL_WRENCH.stop] = W_2

    def setpoint_in(self, data: mujoco.MjData) -> np.ndarray:
        """The setpoint the plugin acts on in ``data``, (30,) (mjcf.flat_setpoint layout)."""
        return data.plugin_state[self._state].copy()

    def prepare(self, data: mujoco.MjData, k: int) -> None:
        """What step k does before mj_step: write the controller's active setpoint if it
        changed (or k = 0). A block of steps sharing one setpoint (native/step_block.py)
        calls this once, before its first step."""
        if k == 0 or self.controller.setpoint is not self._written:
            self.write_setpoint(data, self.controller.setpoint)

    @property
    def held_slice(self) -> slice:
        """Sampled mode: the plugin_state slice of the held sample (`seen`)."""
        if self.mode != "sampled":
            raise ValueError("only a sampled compiled stepper holds a sampled wrench")
        return self._seen

    def step(self, model: mujoco.MjModel, data: mujoco.MjData, k: int) -> None:
        """Advance physics step k (0-based)."""
        self.prepare(data, k)
        mujoco.mj_step(model, data)


def _sampled_layout(nv: int, adr: int, end: int, stepper: CompiledStepper) -> dict[str, int]:
    """Absolute plugin_state offsets of the digital controller's memory, as law_plugin.c's
    read_config lays it out after the setpoint (and the external follower wrench, if any),
    for a plugin instance at [adr, end). Raises ValueError if the plugin's state size
    disagrees (a changed C layout)."""
    P, D = stepper.period_steps, stepper.delay_steps
    sp = stepper.sensor_params
    d = sp.delay_samples if sp is not None else 0
    nqueue = D // P + 2
    size = 2 + nv + 2 + nqueue * (1 + nv) + 1 + 6 + 1 + 6 * d + 1 + 6
    extra = end - adr - SETPOINT_SIZE - size  # 6 with an external follower wrench
    if extra not in (0, 6):
        raise ValueError("the law plugin's state layout differs from native/backend.py's")
    o = adr + SETPOINT_SIZE + extra
    out = {"nqueue": nqueue}
    for key, n in (
        ("k", 1), ("flag", 1), ("held", nv), ("qhead", 1), ("qcount", 1),
        ("queue", nqueue * (1 + nv)), ("primed", 1), ("y", 6), ("fhead", 1), ("fifo", 6 * d),
    ):  # fmt: skip
        out[key] = o
        o += n
    return out


def actuation_scratch(
    model: mujoco.MjModel,
    data: mujoco.MjData,
    scratch: mujoco.MjData,
    setpoint: Setpoint | None,
) -> bool:
    """Make ``scratch``'s next mj_fwdActuation give the actuation ``data``'s compiled law gives
    the state scratch holds: the plugin state copied from ``data``, then, continuous, the
    ``setpoint`` written (the law is evaluated at scratch's state); sampled (``setpoint``
    None), the step marked as sampled already, so the plugin outputs the torque it holds (the
    one held during the step that ended at this state; law_plugin.c's ``o_flag``, right after
    the step counter, which follows the setpoint and, if configured, the external follower
    wrench). A written ``setpoint`` is taken as given (already carried along a
    load path to the state's time): the scratch's ``follow`` flag is cleared. Returns False
    (nothing done) for a model without the plugin.
    """
    instance = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_PLUGIN, INSTANCE_NAME)
    if instance < 0:
        return False
    adr, num = int(model.plugin_stateadr[instance]), int(model.plugin_statenum[instance])
    scratch.plugin_state[adr : adr + num] = data.plugin_state[adr : adr + num]
    if setpoint is None:
        external = instance_config(model, instance)["follower_wrench"] == "external"
        o_flag = SETPOINT_SIZE + (6 if external else 0) + 1  # read_config in law_plugin.c
        scratch.plugin_state[adr + o_flag] = 1.0  # this step sampled: output the held torque
    else:
        scratch.plugin_state[adr : adr + SETPOINT_SIZE] = flat_setpoint(setpoint)
        follow = follow_index(model, instance)
        if follow is not None:
            scratch.plugin_state[follow] = 0.0
    return True
