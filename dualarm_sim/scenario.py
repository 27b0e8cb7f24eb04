"""A scenario: the typed, validated description of one run.

A scenario is data, never code. It is read from a TOML file (a path, or the name of a file in
`scenarios/`), edited from the command line with ``--set key.path=value`` and written back out
fully resolved, so a recording carries the exact run that made it. Every table and key is
optional; a missing key takes the default documented on its dataclass below. Values are
checked on construction, from one table of field specs, and anything wrong (an unknown table
or key, a wrong type, a value out of range, an inconsistent pair) raises `ScenarioError`
naming the dotted key path and what is allowed, before anything runs.

Conventions: SI units (in brackets in each docstring); "scalar or 3-list" gains are stored as
three world-axis values; ints pass as floats (booleans do not); non-finite numbers are refused.
"""

from __future__ import annotations

import copy
import difflib
import json
import math
import tomllib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import MISSING, dataclass, field, fields, replace
from pathlib import Path
from typing import Any, ClassVar, NoReturn, cast

import tomli_w

from dualarm_sim.errors import DualArmError
from dualarm_sim.paths import SCENARIOS_DIR

__all__ = [
    "DEFAULT_SCENARIO",
    "ControllerConfig",
    "ForceStep",
    "InitialConfig",
    "ModelConfig",
    "PathPoint",
    "RecordConfig",
    "RunConfig",
    "Scenario",
    "ScenarioError",
    "TargetStep",
    "TargetsConfig",
    "TestingConfig",
    "apply_override",
    "list_scenarios",
    "load_scenario",
    "parse_override",
    "scenario_from_dict",
    "scenario_to_dict",
    "scenario_to_toml",
]

DEFAULT_SCENARIO = "pp_hold"
_REL_TOL = 1e-9  # relative tolerance of the "integer multiple of model.timestep" checks
# Most physics steps one run may take (run.duration / model.timestep), checked before anything
# is allocated or written. A run's memory is flat in its length (the monitor keeps bounded
# windows) but for 1 bit per step of its last quarter (the saturated flags): 3 MB at the
# bound; its MCAP grows ~1 kB per step (/monitor and /control). 1e8 steps is 28 h at 1 kHz,
# ~1 h of wall time at the compiled pipeline's ~40 us/step. (The Python API's
# ``keep_series=True`` keeps ~1 kB per step in memory: `api.KEEP_SERIES_MAX_STEPS`.)
MAX_STEPS = 100_000_000
_SHOW_CHARS = 80  # a value longer than this is cut in error messages (one line, readable)


class ScenarioError(DualArmError, ValueError):
    """A scenario that cannot run. `field` is the dotted key path ("model.ks") or "" when the
    problem is not one key (a TOML syntax error); `str(err)` is a one-line message."""


# ---------------------------------------------------------------------------- value checks
# A check is `check(value, path) -> normalised value`; it raises ScenarioError naming `path`.
Check = Callable[[Any, str], Any]


def _show(v: Any) -> str:
    """A value as it would be written in TOML, for error messages, cut to _SHOW_CHARS."""
    text = _show_nested(v, 8)
    return text if len(text) <= _SHOW_CHARS else text[: _SHOW_CHARS - 3] + "..."


def _show_nested(v: Any, depth: int) -> str:
    if depth == 0:
        return "..."  # deeply nested input: shown cut, never recursed into
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v[: 2 * _SHOW_CHARS], ensure_ascii=False)
    if isinstance(v, int) and abs(v) > 10**_SHOW_CHARS:
        return f"(an integer of more than {_SHOW_CHARS} digits)"
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_show_nested(x, depth - 1) for x in v[:8]) + "]"
    if isinstance(v, Mapping):
        items = list(v.items())[:8]
        return "{" + ", ".join(f"{k} = {_show_nested(x, depth - 1)}" for k, x in items) + "}"
    return repr(v)


def _g(x: float) -> str:
    return f"{x:g}"


def _fail(path: str, what: str, v: Any) -> NoReturn:
    raise ScenarioError(path, f"{path}: must be {what}, got {_show(v)}")


def _is_num(v: Any) -> bool:
    if not isinstance(v, int | float) or isinstance(v, bool):
        return False
    try:
        return math.isfinite(v)
    except OverflowError:  # an integer beyond float range (hundreds of digits)
        return False


@dataclass(frozen=True)
class _Is:
    """A value for which `ok(value)` holds, described as `what` ("true or false")."""

    what: str
    ok: Callable[[Any], bool]

    def __call__(self, v: Any, path: str) -> Any:
        return copy.deepcopy(v) if self.ok(v) else _fail(path, self.what, v)


def _choice(*options: str) -> _Is:
    allowed = ", ".join(_show(o) for o in options)
    return _Is(f"one of {allowed}", lambda v: isinstance(v, str) and v in options)


_BOOL = _Is("true or false", lambda v: isinstance(v, bool))
_SEED = _Is("an integer >= 0", lambda v: isinstance(v, int) and not isinstance(v, bool) and v >= 0)
_ONE_LINE = _Is("a one-line string", lambda v: isinstance(v, str) and v == "".join(v.splitlines()))
_TABLE = _Is("a table", lambda v: isinstance(v, dict))
_NAME = _Is(
    "an identifier (letters, digits, _ and -) or empty",
    lambda v: isinstance(v, str) and (v == "" or v.replace("_", "").replace("-", "").isalnum()),
)
_ARM = _Is(
    'a shipped arm name ("ur5e", "ur10e") or a path to an MJCF file ending in .xml',
    lambda v: isinstance(v, str) and (v.isidentifier() or (v.endswith(".xml") and len(v) > 4)),
)


def _AXIS(v: Any, path: str) -> tuple[float, ...]:
    """A direction: 3 numbers, not all zero (normalised where used), stored as 3 floats."""
    ok = isinstance(v, list | tuple) and len(v) == 3 and all(_is_num(x) for x in v)
    if not (ok and any(x != 0 for x in v)):
        _fail(path, "a list of 3 numbers, not all zero (a direction) [-]", v)
    return tuple(float(x) for x in v)


_IDENTIFIER = _Is(
    "a non-empty identifier string (a registered controller name)",
    lambda v: isinstance(v, str) and v.isidentifier(),
)


@dataclass(frozen=True)
class _Num:
    """A finite number [unit], stored as float, with optional bounds (`open_*`: strict)."""

    unit: str
    lo: float | None = None
    hi: float | None = None
    open_lo: bool = False
    open_hi: bool = False
    optional: bool = False  # None (key unset) is allowed

    def range_text(self) -> str:
        if self.hi is None:
            return "" if self.lo is None else f"{'>' if self.open_lo else '>='} {_g(self.lo)}"
        if self.lo is None:
            return f"{'<' if self.open_hi else '<='} {_g(self.hi)}"
        lb, rb = "(" if self.open_lo else "[", ")" if self.open_hi else "]"
        return f"in {lb}{_g(self.lo)}, {_g(self.hi)}{rb}"

    def ok(self, v: Any) -> bool:
        if not _is_num(v):
            return False
        lo_ok = self.lo is None or (v > self.lo if self.open_lo else v >= self.lo)
        return lo_ok and (self.hi is None or (v < self.hi if self.open_hi else v <= self.hi))

    def __call__(self, v: Any, path: str) -> float | None:
        if v is None and self.optional:
            return None
        if not self.ok(v):
            _fail(
                path, " ".join(filter(None, ("a number", self.range_text(), f"[{self.unit}]"))), v
            )
        return float(v)


@dataclass(frozen=True)
class _Gain3:
    """A scalar or a list of 3 world-axis values, each accepted by `each`; stored as 3 floats."""

    each: _Num

    def __call__(self, v: Any, path: str) -> tuple[float, ...]:
        vals = list(v) if isinstance(v, list | tuple) else [v] * 3
        if len(vals) != 3 or not all(self.each.ok(x) for x in vals):
            rng = self.each.range_text()
            _fail(path, f"a number {rng} or a list of 3 such numbers [{self.each.unit}]", v)
        return tuple(float(x) for x in vals)


@dataclass(frozen=True)
class _Vec:
    """Exactly `n` numbers [unit], each |x| <= bound, or Euclidean norm <= bound if `norm`."""

    n: int
    bound: float
    unit: str
    norm: bool = False

    def __call__(self, v: Any, path: str) -> tuple[float, ...]:
        ok = isinstance(v, list | tuple) and len(v) == self.n and all(_is_num(x) for x in v)
        if ok:
            ok = math.hypot(*v) <= self.bound if self.norm else max(map(abs, v)) <= self.bound
        if not ok:
            what = "Euclidean norm" if self.norm else "each |value|"
            _fail(path, f"a list of {self.n} numbers, {what} <= {_g(self.bound)} [{self.unit}]", v)
        return tuple(float(x) for x in v)


@dataclass(frozen=True)
class _Steps:
    """A list of tables, each built into `item` (a record with time `t`), t strictly increasing."""

    item: type[_Record]

    def __call__(self, v: Any, path: str) -> tuple[Any, ...]:
        if not isinstance(v, list | tuple):
            _fail(path, f"a list of tables {{{', '.join(self.item.keys())}}}", v)
        out: tuple[Any, ...] = tuple(
            x if isinstance(x, self.item) else _build(self.item, x, f"{path}[{i}]")
            for i, x in enumerate(v)
        )
        for i in range(1, len(out)):
            if not out[i].t > out[i - 1].t:
                _fail(f"{path}[{i}].t", f"strictly increasing (> {_g(out[i - 1].t)} [s])", out[i].t)
        return out


def _f(default: Any, check: Check) -> Any:
    """A dataclass field: its default and the check that validates and normalises it."""
    return field(default=default, metadata={"check": check})


class _Record:
    """Base of every scenario record: validates and normalises its fields on construction."""

    _path: ClassVar[str]  # key path prefix in error messages ("model")
    __dataclass_fields__: ClassVar[dict[str, Any]]  # every subclass is a dataclass

    def __post_init__(self) -> None:
        for f in fields(self):
            value = f.metadata["check"](getattr(self, f.name), f"{self._path}.{f.name}")
            object.__setattr__(self, f.name, value)

    @classmethod
    def keys(cls) -> list[str]:
        return [f.name for f in fields(cls)]


def _build(cls: type[_Record], raw: Any, path: str) -> Any:
    """Build `cls` from a TOML table, refusing unknown and missing keys with their key paths."""
    if not isinstance(raw, Mapping):
        _fail(path, "a table", raw)
    allowed = cls.keys()
    for key in raw:
        if key not in allowed:
            near = difflib.get_close_matches(str(key), allowed, n=1)
            hint = f"; did you mean {near[0]}?" if near else ""
            msg = f"unknown key {path}.{key} (allowed keys in [{path}]: {', '.join(allowed)}){hint}"
            raise ScenarioError(f"{path}.{key}", msg)
    for f in fields(cls):
        if f.name not in raw and f.default is MISSING and f.default_factory is MISSING:
            msg = f"{path}: missing key {f.name} (required keys: {', '.join(allowed)})"
            raise ScenarioError(f"{path}.{f.name}", msg)
    checks = {f.name: f.metadata["check"] for f in fields(cls)}
    return cls(**{key: checks[key](value, f"{path}.{key}") for key, value in raw.items()})


# ---------------------------------------------------------------------------------- records
@dataclass(frozen=True)
class TargetStep(_Record):
    """At time `t` [s] (0 < t < run.duration) both arms' targets, i.e. the object, move to
    home + `offset` [m] (world frame, Euclidean norm <= 0.3)."""

    _path: ClassVar[str] = "TargetStep"
    t: float = _f(MISSING, _Num("s", 0.0, open_lo=True))
    offset: tuple[float, float, float] = _f(MISSING, _Vec(3, 0.3, "m", norm=True))


@dataclass(frozen=True)
class PathPoint(_Record):
    """A waypoint of the load frame's path (THEORY section 7): at time `t` [s] > 0 the load
    frame is at home + `offset` [m] (world frame, Euclidean norm <= 0.5), rotated by `angle`
    [rad] (|angle| <= pi, default 0) about targets.path_axis. Between waypoints (and from the
    home pose at t = 0 to the first) a minimum-jerk quintic. A waypoint at or after
    run.duration is allowed: the run then ends on the way."""

    _path: ClassVar[str] = "PathPoint"
    t: float = _f(MISSING, _Num("s", 0.0, open_lo=True))
    offset: tuple[float, float, float] = _f(MISSING, _Vec(3, 0.5, "m", norm=True))
    angle: float = _f(0.0, _Num("rad", -math.pi, math.pi))


@dataclass(frozen=True)
class ForceStep(_Record):
    """From time `t` [s] (0 <= t < run.duration) the PF desired force is `force` [N] along the
    load axis, positive squeezes."""

    _path: ClassVar[str] = "ForceStep"
    t: float = _f(MISSING, _Num("s", 0.0))
    force: float = _f(MISSING, _Num("N"))


@dataclass(frozen=True)
class RunConfig(_Record):
    """[run]. name: the scenario's name ("" = the file stem; a resolved scenario.toml carries
    it, so a run directory's copy runs under the same name); description: one line shown by
    `dualarm list`; duration [s] > 0; seed: int >= 0, the run's only source of randomness."""

    _path: ClassVar[str] = "run"
    name: str = _f("", _NAME)
    description: str = _f("", _ONE_LINE)
    duration: float = _f(3.0, _Num("s", 0.0, open_lo=True))
    seed: int = _f(0, _SEED)


@dataclass(frozen=True)
class ModelConfig(_Record):
    """[model], the physical world.

    ks [N/m] > 0 and kr [N m/rad] >= 0: force-sensor translational and rotational stiffness.
    load_mass [kg] > 0, load_length [m] in [0.05, 1], load_radius [m] > 0: the bar held.
    base_distance [m] in [0.4, 2.0]: distance between the two arm bases along x; unset = by
    reach, 0.30 m + both arm classes' home reach (1.0 m for two UR5e, 1.135 m UR10e + UR5e).
    leader_arm, follower_arm: arm class, a shipped name ("ur5e", "ur10e") or the path of an
    MJCF file meeting the arm contract (dualarm_sim/arms.py, README "Arm classes").
    joint_frictionloss [N m] >= 0: dry friction on every arm joint (MuJoCo's frictionloss);
    unset = each arm class's own (0 for the shipped UR5e and UR10e: UR publishes no joint
    friction; a user file keeps what it states). Booked in the audit as constraint power.
    integrator: MuJoCo integrator, "Euler" | "implicitfast" | "RK4"; timestep [s] in (0, 0.01].
    armature [kg m^2] >= 0: reflected rotor inertia per joint; joint_damping [N m s/rad] >= 0.
    gravity [m/s^2] >= 0: magnitude along -z (0 turns gravity off).
    torque_limit_scale [-] in (0, 1]: multiplies every joint's published torque limit
    (actuatorfrcrange, which clamps law + gravity compensation), to provoke saturation.
    """

    _path: ClassVar[str] = "model"
    ks: float = _f(1.0e4, _Num("N/m", 0.0, open_lo=True))
    kr: float = _f(50.0, _Num("N m/rad", 0.0))
    load_mass: float = _f(2.0, _Num("kg", 0.0, open_lo=True))
    load_length: float = _f(0.30, _Num("m", 0.05, 1.0))
    load_radius: float = _f(0.02, _Num("m", 0.0, open_lo=True))
    base_distance: float | None = _f(None, _Num("m", 0.4, 2.0, optional=True))
    integrator: str = _f("RK4", _choice("Euler", "implicitfast", "RK4"))
    timestep: float = _f(0.001, _Num("s", 0.0, 0.01, open_lo=True))
    armature: float = _f(0.1, _Num("kg m^2", 0.0))
    joint_damping: float = _f(0.0, _Num("N m s/rad", 0.0))
    gravity: float = _f(9.81, _Num("m/s^2", 0.0))
    torque_limit_scale: float = _f(1.0, _Num("-", 0.0, 1.0, open_lo=True))
    leader_arm: str = _f("ur5e", _ARM)
    follower_arm: str = _f("ur5e", _ARM)
    joint_frictionloss: float | None = _f(None, _Num("N m", 0.0, optional=True))


@dataclass(frozen=True)
class ControllerConfig(_Record):
    """[controller], the law and how it is executed (THEORY section 3).

    strategy: registered controller plugin name ("pp", "pf", or an entry point; checked by the
    registry, not here). mode: "continuous" (evaluated inside every integrator stage) |
    "sampled" (zero-order hold at rate_hz [Hz] in [1, 1e6], output delayed by delay_ms [ms]
    >= 0; the period and the delay must be integer multiples of model.timestep).
    backend: "compiled" (the law as a MuJoCo engine plugin, dualarm_sim/native/: PP and PF,
    continuous and sampled) | "python" (the reference, and every third-party plugin) | "auto"
    (compiled when the library loads and the run can use it, else python).
    Sensor chain of a sampled controller (controllers/sensing.py; each needs mode = "sampled"),
    applied to the sensed wrench F_s the law uses, once per control sample, in this order:
    sensor_noise_N [N] >= 0 and sensor_noise_Nm [N m] >= 0: std of zero-mean Gaussian noise on
    each force / torque component, seeded from run.seed; sensor_filter_hz [Hz] >= 0 and below
    rate_hz/2: first-order low-pass, alpha = 1 - exp(-2 pi fc / rate_hz), 0 = off;
    sensor_delay_ms [ms] >= 0: sensor delay, an integer multiple of the control period.
    kp [N/m] >= 0 and kv [N s/m] >= 0: translational PD gains, tuples of 3 world-axis values
    (kp = 0 is allowed: a free arm; the monitor then reports V as not positive definite).
    kp_rot [N m/rad] >= 0 and kv_rot [N m s/rad] >= 0: rotational PD gains.
    kf [-] >= 0 (3 values): PF follower force gain. force_desired [N]: PF F_d along the load
    axis, positive squeezes; force_from_targets: use F_d = model.ks * targets.squeeze (paper
    (4.47)) instead; force_steps: F_d schedule, tuple of `ForceStep`.
    follower_kv [N s/m] >= 0, follower_kv_rot [N m s/rad] >= 0: optional PF follower damping
    (0 = the paper's law). load_mass_estimate [kg] >= 0: load mass the gravity compensation
    uses, None = model.load_mass (exact). options: free-form table for third-party plugins.
    """

    _path: ClassVar[str] = "controller"
    strategy: str = _f("pp", _IDENTIFIER)
    mode: str = _f("continuous", _choice("continuous", "sampled"))
    backend: str = _f("auto", _choice("auto", "compiled", "python"))
    rate_hz: float = _f(1000.0, _Num("Hz", 1.0, 1e6))
    delay_ms: float = _f(0.0, _Num("ms", 0.0))
    sensor_noise_N: float = _f(0.0, _Num("N", 0.0))
    sensor_noise_Nm: float = _f(0.0, _Num("N m", 0.0))
    sensor_filter_hz: float = _f(0.0, _Num("Hz", 0.0))
    sensor_delay_ms: float = _f(0.0, _Num("ms", 0.0))
    kp: tuple[float, float, float] = _f(1000.0, _Gain3(_Num("N/m", 0.0)))
    kv: tuple[float, float, float] = _f(100.0, _Gain3(_Num("N s/m", 0.0)))
    kp_rot: float = _f(50.0, _Num("N m/rad", 0.0))
    kv_rot: float = _f(5.0, _Num("N m s/rad", 0.0))
    kf: tuple[float, float, float] = _f(1.0, _Gain3(_Num("-", 0.0)))
    force_desired: float = _f(10.0, _Num("N"))
    force_from_targets: bool = _f(False, _BOOL)
    force_steps: tuple[ForceStep, ...] = _f((), _Steps(ForceStep))
    follower_kv: float = _f(0.0, _Num("N s/m", 0.0))
    follower_kv_rot: float = _f(0.0, _Num("N m s/rad", 0.0))
    load_mass_estimate: float | None = _f(None, _Num("kg", 0.0, optional=True))
    options: dict[str, Any] = field(default_factory=dict, metadata={"check": _TABLE})


@dataclass(frozen=True)
class TargetsConfig(_Record):
    """[targets]. squeeze [m] in (-0.1, 0.1): target mismatch along the load axis, positive
    squeezes; steps: setpoint steps of the object, tuple of `TargetStep`; path: waypoints of
    the load frame, tuple of `PathPoint` (both arms' targets and the PF desired force follow
    it rigidly, minimum-jerk between waypoints, THEORY section 7); path_axis [-]: the fixed
    world axis of the path's rotation (3 numbers, normalised; default z)."""

    _path: ClassVar[str] = "targets"
    squeeze: float = _f(0.0, _Num("m", -0.1, 0.1, open_lo=True, open_hi=True))
    steps: tuple[TargetStep, ...] = _f((), _Steps(TargetStep))
    path: tuple[PathPoint, ...] = _f((), _Steps(PathPoint))
    path_axis: tuple[float, float, float] = _f((0.0, 0.0, 1.0), _AXIS)


_ZERO6 = (0.0,) * 6


@dataclass(frozen=True)
class InitialConfig(_Record):
    """[initial], the state at t = 0: joint velocities [rad/s] (6 values, each |.| <= 5) and
    joint position offsets from the home keyframe [rad] (6 values, each |.| <= 0.5)."""

    _path: ClassVar[str] = "initial"
    leader_qvel: tuple[float, ...] = _f(_ZERO6, _Vec(6, 5.0, "rad/s"))
    follower_qvel: tuple[float, ...] = _f(_ZERO6, _Vec(6, 5.0, "rad/s"))
    leader_qpos_offset: tuple[float, ...] = _f(_ZERO6, _Vec(6, 0.5, "rad"))
    follower_qpos_offset: tuple[float, ...] = _f(_ZERO6, _Vec(6, 0.5, "rad"))


@dataclass(frozen=True)
class TestingConfig(_Record):
    """[testing], options meant for tests only. joint_power_injection [N m s/rad] >= 0: adds
    +c*qd to every joint torque (negative damping), to check that the monitor catches it."""

    __test__: ClassVar[bool] = False  # not a pytest test class
    _path: ClassVar[str] = "testing"
    joint_power_injection: float = _f(0.0, _Num("N m s/rad", 0.0))


@dataclass(frozen=True)
class RecordConfig(_Record):
    """[record]. mcap: write run.mcap; rerun: "save" (run.rrd) | "spawn" (live viewer) | "off";
    tf_rate_hz [Hz] > 0: rate of body poses on /tf."""

    _path: ClassVar[str] = "record"
    mcap: bool = _f(True, _BOOL)
    rerun: str = _f("save", _choice("save", "spawn", "off"))
    tf_rate_hz: float = _f(100.0, _Num("Hz", 0.0, open_lo=True))


_TABLES: dict[str, type[_Record]] = {
    "run": RunConfig,
    "model": ModelConfig,
    "controller": ControllerConfig,
    "targets": TargetsConfig,
    "initial": InitialConfig,
    "testing": TestingConfig,
    "record": RecordConfig,
}


_SENSOR_KEYS = ("sensor_noise_N", "sensor_noise_Nm", "sensor_filter_hz", "sensor_delay_ms")


def _is_multiple(x: float, dt: float) -> bool:
    n = x / dt
    return abs(n - round(n)) <= _REL_TOL * max(n, 1.0)


@dataclass(frozen=True)
class Scenario:
    """One run, fully described. `name` is run.name or the file stem (run.name mirrors it);
    the rest mirrors the TOML tables.
    Construction runs the cross-field checks (sampled-mode timing, the sensor chain's needs,
    step times < duration)."""

    name: str
    model: ModelConfig = field(default_factory=ModelConfig)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    targets: TargetsConfig = field(default_factory=TargetsConfig)
    initial: InitialConfig = field(default_factory=InitialConfig)
    run: RunConfig = field(default_factory=RunConfig)
    testing: TestingConfig = field(default_factory=TestingConfig)
    record: RecordConfig = field(default_factory=RecordConfig)

    def __post_init__(self) -> None:
        if not (isinstance(self.name, str) and self.name):
            _fail("name", "a non-empty string", self.name)
        for key, cls in _TABLES.items():
            if not isinstance(getattr(self, key), cls):
                _fail(key, f"a {cls.__name__}", getattr(self, key))
        if self.run.name != self.name:  # `name` is authoritative; run.name mirrors it
            object.__setattr__(self, "run", replace(self.run, name=self.name))
        c, dt, T = self.controller, self.model.timestep, self.run.duration
        if T / dt > MAX_STEPS:
            what = f"<= {MAX_STEPS} physics steps ({_g(MAX_STEPS * dt)} s at model.timestep = "
            what += f"{_g(dt)} s; scenario.MAX_STEPS) [s]"
            _fail("run.duration", what, T)
        if c.mode == "sampled":
            if c.rate_hz * dt > 1.0 + _REL_TOL:
                _fail("controller.rate_hz", f"<= 1/model.timestep = {_g(1 / dt)} [Hz]", c.rate_hz)
            if not _is_multiple(1.0 / c.rate_hz, dt):
                n = 1.0 / (c.rate_hz * dt)
                msg = "controller.rate_hz: must make the control period 1/rate_hz an integer "
                msg += f"multiple of model.timestep = {_g(dt)} s, got {_g(c.rate_hz)} Hz "
                msg += f"(period = {n:.4g} timesteps)"
                raise ScenarioError("controller.rate_hz", msg)
            if not _is_multiple(c.delay_ms * 1e-3, dt):
                what = f"an integer multiple of model.timestep ({_g(dt * 1e3)} ms)"
                _fail("controller.delay_ms", what, c.delay_ms)
            nyquist = c.rate_hz / 2.0
            if c.sensor_filter_hz >= nyquist:
                what = f"0 (off) or below controller.rate_hz/2 = {_g(nyquist)} [Hz] (Nyquist)"
                _fail("controller.sensor_filter_hz", what, c.sensor_filter_hz)
            if not _is_multiple(c.sensor_delay_ms * 1e-3 * c.rate_hz, 1.0):
                what = "an integer multiple of the control period 1/controller.rate_hz "
                what += f"({_g(1e3 / c.rate_hz)} ms)"
                _fail("controller.sensor_delay_ms", what, c.sensor_delay_ms)
        else:
            if c.delay_ms != 0.0:
                what = '0 [ms] unless controller.mode = "sampled"'
                _fail("controller.delay_ms", what, c.delay_ms)
            for key in _SENSOR_KEYS:
                value = getattr(c, key)
                if value != 0.0:
                    raise ScenarioError(
                        f"controller.{key}",
                        f'controller.{key}: needs controller.mode = "sampled" (the sensor chain '
                        f"acts on a digital controller's samples), got {_show(value)}",
                    )
        for path, times in (
            ("controller.force_steps", [step.t for step in c.force_steps]),
            ("targets.steps", [step.t for step in self.targets.steps]),
        ):
            for i, t in enumerate(times):
                if not t < T:
                    _fail(f"{path}[{i}].t", f"< run.duration = {_g(T)} [s]", t)


# ------------------------------------------------------------------------------ conversions
def scenario_from_dict(name: str, raw: Mapping[str, Any]) -> Scenario:
    """Validate a raw (TOML-shaped) dict and build the `Scenario` called `name`."""
    for key in raw:
        if key not in _TABLES:
            raise ScenarioError(
                str(key), f"unknown table [{key}] (allowed tables: {', '.join(_TABLES)})"
            )
    tables = {key: _build(cls, raw.get(key, {}), key) for key, cls in _TABLES.items()}
    name = tables["run"].name or name
    tables["run"] = replace(tables["run"], name=name)  # Scenario.name == run.name, always
    return Scenario(name=name, **tables)


def _plain(v: Any) -> Any:
    """A record value as a TOML value (tuples -> lists, records -> tables)."""
    if isinstance(v, _Record):
        return {f.name: _plain(getattr(v, f.name)) for f in fields(v)}
    if isinstance(v, tuple | list):
        return [_plain(x) for x in v]
    return copy.deepcopy(v)


def scenario_to_dict(s: Scenario) -> dict[str, Any]:
    """Every table and key of `s`, fully resolved (`load_mass_estimate` and `base_distance`
    only if set)."""
    out = {key: _plain(getattr(s, key)) for key in _TABLES}
    if out["controller"]["load_mass_estimate"] is None:
        del out["controller"]["load_mass_estimate"]
    for key in ("base_distance", "joint_frictionloss"):  # unset: by the arm classes
        if out["model"][key] is None:  # (TOML has no null)
            del out["model"][key]
    return out


def scenario_to_toml(s: Scenario) -> str:
    """`s` as TOML text: every key resolved; `load_scenario` of it gives `s` back."""
    header = (
        f"# Scenario {s.name!r}, fully resolved. Every field is documented, with its "
        "unit,\n# in dualarm_sim/scenario.py and the README.\n\n"
    )
    return header + tomli_w.dumps(scenario_to_dict(s))


# --------------------------------------------------------------------------- loading, --set
def parse_override(text: str) -> tuple[tuple[str, ...], Any]:
    """Parse ``"key.path=value"``: the value as a TOML value, else as a bare string.

    Example: ``"controller.kp=[100,200,300]"`` -> ``(("controller", "kp"), [100, 200, 300])``.
    """
    key, sep, value = text.partition("=")
    path = tuple(part.strip() for part in key.strip().split("."))
    if not sep or len(path) < 2 or not all(path):
        raise ScenarioError(
            "--set",
            f"--set {_show(text)}: malformed override, expected "
            "table.key=value (e.g. model.ks=2e4)",
        )
    where = f"--set {'.'.join(path)}"
    try:
        return path, tomllib.loads(f"v = {value.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        return path, value.strip()
    except RecursionError:
        raise ScenarioError("--set", f"{where}: value nested too deeply") from None
    except ValueError:  # an integer beyond Python's 4300-digit int-from-text limit
        msg = f"{where}: a number too long to read (> 4300 digits)"
        raise ScenarioError("--set", msg) from None


def apply_override(raw: dict[str, Any], path: tuple[str, ...], value: Any) -> None:
    """Set the (parsed, `parse_override`) key path to value in a raw TOML-shaped dict."""
    node = raw
    for depth, part in enumerate(path[:-1]):
        node = node.setdefault(part, {})
        if not isinstance(node, dict):
            where = ".".join(path[: depth + 1])
            raise ScenarioError(where, f"--set {'.'.join(path)}: {where} is not a table")
    node[path[-1]] = value


def _read_toml(path: Path) -> dict[str, Any]:
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError("", f"{path}: TOML syntax error: {exc}") from None
    except RecursionError:
        raise ScenarioError("", f"{path}: arrays or tables nested too deeply") from None
    except ValueError:  # an integer beyond Python's 4300-digit int-from-text limit
        raise ScenarioError("", f"{path}: a number too long to read (> 4300 digits)") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError("", f"{path}: cannot read scenario file: {exc}") from None


def _shipped() -> list[Path]:
    return sorted(SCENARIOS_DIR.glob("*.toml"))


def load_scenario(source: str | Path, overrides: Sequence[str] = ()) -> Scenario:
    """Load a scenario from a .toml path or a shipped name ("pp_hold"), apply ``--set``
    overrides to the raw table and validate. The scenario's name is the file stem."""
    text = str(source)
    if isinstance(source, Path) or text.endswith(".toml") or "/" in text or "\\" in text:
        path = Path(source)
        if not path.is_file():
            raise ScenarioError("", f"scenario file not found: {path}")
    else:
        path = SCENARIOS_DIR / f"{text}.toml"
        if not path.is_file():
            names = ", ".join(p.stem for p in _shipped())
            raise ScenarioError("", f"unknown scenario {_show(text)} (available: {names})")
    raw = _read_toml(path)
    for override in overrides:
        apply_override(raw, *parse_override(override))
    return scenario_from_dict(path.stem, raw)


def list_scenarios() -> list[tuple[str, str]]:
    """(name, description) of every shipped scenario, sorted by name."""
    return [(p.stem, load_scenario(p).run.description) for p in _shipped()]


def key_unit(key: str) -> str | None:
    """Unit of a scenario key as its check states it (``"model.ks"`` -> ``"N/m"``), None for a
    key without one (a choice, a flag, a table) or an unknown key. ``[i]`` suffixes are ignored.
    """
    table, _, name = key.partition(".")
    record = _TABLES.get(table)
    name = name.split("[", 1)[0]
    found = [f for f in fields(cast(Any, record)) if f.name == name] if record is not None else []
    if not found:
        return None
    check = found[0].metadata["check"]
    check = check.each if isinstance(check, _Gain3) else check
    return check.unit if isinstance(check, _Num | _Vec) else None
