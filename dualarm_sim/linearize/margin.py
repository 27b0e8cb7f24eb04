"""`margin`: where stability ends along one scenario parameter, on the linearisation.

The boundary is where the closed loop's spectral radius (`linearize`, per physics step or per
control period) crosses 1: the linearised verdict changes between "stable"/"marginal" and
"unstable" (the marginal band, VERDICT_TOL wide for simple eigenvalues, belongs to the stable
side: it is not growth).

Search
    1. A scan of SCAN_POINTS values across the range (geometric when LO > 0 and HI/LO >=
       GEOMETRIC_RATIO, else even), each linearised (~50-100 ms; no cross-check): the first
       neighbouring pair whose verdicts differ brackets the boundary. None: no crossing in the
       range (exit 3). A boundary narrower than a scan cell that crosses twice is missed:
       raise ``--points``.
    2. Bisection on that bracket, geometric or arithmetic like the scan, until its width is
       at most ``rtol`` times its upper end (default DEFAULT_RTOL) or, for a parameter that
       lives on a grid (below), until its ends are neighbours on the grid.
    3. The reported boundary: |lambda| = 1 of the critical mode interpolated linearly between
       the bracket's ends (`_interpolate`; inside the bracket by construction; on a grid the
       bracket itself is the answer and the boundary its midpoint).
    4. Confirmation by simulation (`compare.simulate`) at CONFIRM_OFFSET beyond each end of
       the bracket (on a grid: the bracket's ends): the stable side must not be "lost" (run
       diverged, saturated oscillation, still growing, or stability "unstable"/"diverged"),
       the unstable side must be. ``agrees`` says whether both held.

Grid parameters (the scenario allows only these values): ``controller.delay_ms`` (multiples
of model.timestep), ``controller.sensor_delay_ms`` (multiples of the control period),
``controller.rate_hz`` in sampled mode (control period = an integer number of physics steps)
and ``model.timestep`` in sampled mode (an integer number of steps per control period). They
are searched over that integer.

Critical mode: the most dangerous mode (largest |lambda|) at the unstable end: frequency,
growth rate log|lambda|/T [1/s], damping ratio, dominant joints (hence the arm) and tool axes.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from dualarm_sim.linearize.api import linearize
from dualarm_sim.linearize.compare import Simulated, simulate
from dualarm_sim.linearize.modes import CONTROLLER_STATE
from dualarm_sim.linearize.results import Linearization, Mode
from dualarm_sim.scenario import Scenario, ScenarioError, load_scenario, scenario_to_dict

DEFAULT_RTOL = 1e-3  # bracket width / boundary: finer than any scenario parameter is known
SCAN_POINTS = 9
GEOMETRIC_RATIO = 10.0  # a range spanning a decade or more is scanned and bisected in log
CONFIRM_OFFSET = 0.05  # simulate 5 % beyond each bracket end: growth there is visible in 1 s
MAX_BISECTIONS = 60
DEFAULT_RANGE_FACTOR = 10.0  # no --range: [value / 10, value * 10]


@dataclass(frozen=True)
class Probe:
    """One linearised point: the parameter's value, rho, the linearised verdict."""

    value: float
    spectral_radius: float
    verdict: str
    lin: Linearization = field(repr=False)

    @property
    def unstable(self) -> bool:
        return self.verdict == "unstable"


@dataclass(frozen=True)
class Confirmation:
    """A simulation at one value: its status, stability, outcome and whether it was lost."""

    value: float
    status: str
    stability: str | None
    outcome: str
    lost: bool


@dataclass(frozen=True)
class Margin:
    """The result of `margin` (module docstring). ``found`` False: no crossing in the range;
    then boundary, bracket and mode are None. ``bracket``: (lo, hi) values, ``bracket_rho``
    their spectral radii; ``stable_side``: "below" or "above" the boundary. ``tolerance``: the
    bracket width it was bisected to (relative, or "grid")."""

    scenario: str
    param: str
    range: tuple[float, float]
    found: bool
    scan: tuple[Probe, ...]
    boundary: float | None = None
    bracket: tuple[float, float] | None = None
    bracket_rho: tuple[float, float] | None = None
    stable_side: str | None = None
    tolerance: str = ""
    bisections: int = 0
    critical_mode: Mode | None = None
    critical_period_s: float | None = None
    confirmations: tuple[Confirmation, ...] = ()
    agrees: bool | None = None
    info: dict[str, Any] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        from dualarm_sim.linearize.results import _json_safe

        mode = self.critical_mode
        out: dict[str, Any] = {
            "scenario": self.scenario,
            "param": self.param,
            "range": list(self.range),
            "found": self.found,
            "boundary": self.boundary,
            "bracket": None if self.bracket is None else list(self.bracket),
            "bracket_spectral_radius": None if self.bracket_rho is None else list(self.bracket_rho),
            "stable_side": self.stable_side,
            "tolerance": self.tolerance,
            "bisections": self.bisections,
            "critical_mode": None
            if mode is None
            else {
                **mode.as_dict(),
                "growth_rate_per_s": _growth(mode, self.critical_period_s),
                "arm": _arm(mode),
            },
            "confirmations": [c.__dict__ for c in self.confirmations],
            "agrees_with_simulation": self.agrees,
            "scan": [
                {"value": p.value, "spectral_radius": p.spectral_radius, "verdict": p.verdict}
                for p in self.scan
            ],
            **self.info,
        }
        return _json_safe(out)


def _growth(mode: Mode, period: float | None) -> float | None:
    if period is None or mode.magnitude <= 0:
        return None
    return math.log(mode.magnitude) / period


def _arm(mode: Mode) -> str:
    """Which arm the mode moves: the arm of its dominant joints, "both", or the controller."""
    arms = {name.split("/")[0] for name, _ in mode.joints if name != CONTROLLER_STATE}
    if not arms:
        return "controller state"
    return arms.pop() if len(arms) == 1 else "both"


@dataclass(frozen=True)
class _Axis:
    """How the search moves along the parameter: value(u) for u in [u_lo, u_hi]; integer u
    for grid parameters."""

    u_lo: float
    u_hi: float
    value: Callable[[float], float]
    grid: bool
    geometric: bool

    def points(self, n: int) -> list[float]:
        if self.grid:
            lo, hi = int(self.u_lo), int(self.u_hi)
            us = sorted({round(lo + (hi - lo) * i / (n - 1)) for i in range(n)})
            return [float(u) for u in us]
        if self.geometric:
            r = self.u_hi / self.u_lo
            return [self.u_lo * r ** (i / (n - 1)) for i in range(n)]
        return [self.u_lo + (self.u_hi - self.u_lo) * i / (n - 1) for i in range(n)]

    def mid(self, a: float, b: float) -> float:
        if self.grid:
            return float((int(a) + int(b)) // 2)
        return math.sqrt(a * b) if self.geometric else 0.5 * (a + b)

    def done(self, a: float, b: float, rtol: float) -> bool:
        if self.grid:
            return abs(int(b) - int(a)) <= 1
        va, vb = self.value(a), self.value(b)
        return abs(vb - va) <= rtol * max(abs(va), abs(vb))


def _current_value(scenario: Scenario, param: str) -> float:
    table, _, key = param.partition(".")
    raw = scenario_to_dict(scenario)
    if table not in raw or not key or key not in raw[table] or "." in key:
        raise ScenarioError(
            "--param", f"--param {param}: not a scenario key (e.g. model.ks, controller.kp)"
        )
    v = raw[table][key]
    if isinstance(v, list | tuple) and v and all(isinstance(x, int | float) for x in v):
        if any(x != v[0] for x in v):
            raise ScenarioError(
                "--param", f"--param {param}: has per-axis values {list(v)}; set one value first"
            )
        v = v[0]
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise ScenarioError("--param", f"--param {param}: not a numeric key (value {v!r})")
    return float(v)


def _axis(scenario: Scenario, param: str, lo: float, hi: float) -> _Axis:
    """The search axis for ``param`` over [lo, hi] (module docstring, grid parameters)."""
    dt = scenario.model.timestep
    c = scenario.controller
    sampled = c.mode == "sampled"

    def grid(quantum: float, inverse: bool = False, numerator: float = 1.0) -> _Axis:
        if inverse:  # value = numerator / (n * quantum): n from hi down to lo
            n_lo = math.ceil(numerator / (hi * quantum) - 1e-9)
            n_hi = math.floor(numerator / (lo * quantum) + 1e-9) if lo > 0 else n_lo + 10**6
            n_lo = max(n_lo, 1)

            def value(u: float) -> float:
                return numerator / (round(u) * quantum)
        else:
            n_lo, n_hi = math.ceil(lo / quantum - 1e-9), math.floor(hi / quantum + 1e-9)

            def value(u: float) -> float:
                return round(u) * quantum

        if n_hi - n_lo < 1:
            raise ScenarioError(
                "--range", f"--range {lo:g}:{hi:g}: holds fewer than two allowed values of {param}"
            )
        return _Axis(float(n_lo), float(n_hi), value, True, False)

    if param == "controller.delay_ms" and sampled:
        return grid(dt * 1e3)
    if param == "controller.sensor_delay_ms" and sampled:
        return grid(1e3 / c.rate_hz)
    if param == "controller.rate_hz" and sampled:
        return grid(dt, inverse=True)
    if param == "model.timestep" and sampled:
        return grid(c.rate_hz, inverse=True)
    geometric = lo > 0 and hi / lo >= GEOMETRIC_RATIO
    return _Axis(lo, hi, lambda u: u, False, geometric)


def _at(source: str, overrides: Sequence[str], param: str, value: float) -> Scenario:
    return load_scenario(source, [*overrides, f"{param}={float(value)!r}"])


def margin(
    source: str,
    param: str,
    *,
    overrides: Sequence[str] = (),
    value_range: tuple[float, float] | None = None,
    rtol: float = DEFAULT_RTOL,
    points: int = SCAN_POINTS,
    confirm: bool = True,
    confirm_duration: float | None = None,
) -> Margin:
    """The stability boundary of scenario ``source`` (shipped name or .toml path, with
    ``overrides``) along ``param`` over ``value_range`` (default: the scenario's value / 10 to
    * 10). ``confirm``: simulate either side (``confirm_duration`` [s], None = the scenario's
    duration). Raises ScenarioError for a bad parameter, range or scenario."""
    base = load_scenario(source, overrides)
    current = _current_value(base, param)
    if value_range is None:
        if current <= 0:
            raise ScenarioError(
                "--range", f"--range: needed, {param} = {current:g} gives no default range"
            )
        value_range = (current / DEFAULT_RANGE_FACTOR, current * DEFAULT_RANGE_FACTOR)
    lo, hi = value_range
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
        raise ScenarioError("--range", f"--range {lo:g}:{hi:g}: needs finite LO < HI")
    if not rtol > 0:
        raise ScenarioError("--rtol", f"--rtol {rtol:g}: must be > 0")
    if points < 2:
        raise ScenarioError("--points", f"--points {points}: must be >= 2")
    axis = _axis(base, param, lo, hi)
    cache: dict[float, Probe] = {}

    def probe(u: float) -> Probe:
        if u not in cache:
            value = axis.value(u)
            lin = linearize(_at(source, overrides, param, value), cross_check=False)
            cache[u] = Probe(value, lin.spectral_radius, lin.verdict, lin)
        return cache[u]

    us = axis.points(points)
    scan = tuple(probe(u) for u in us)
    info = {"strategy": base.controller.strategy, "mode": base.controller.mode,
            "integrator": base.model.integrator}  # fmt: skip
    pairs = itertools.pairwise(us)
    pair = next(((a, b) for a, b in pairs if probe(a).unstable != probe(b).unstable), None)
    if pair is None:
        return Margin(base.name, param, (lo, hi), False, scan, info=info)
    a, b = pair
    n = 0
    while not axis.done(a, b, rtol) and n < MAX_BISECTIONS:
        m = axis.mid(a, b)
        if m in (a, b):
            break
        if probe(m).unstable == probe(a).unstable:
            a = m
        else:
            b = m
        n += 1
    pa, pb = probe(a), probe(b)
    if pa.value > pb.value:
        pa, pb = pb, pa
    stable, unstable = (pa, pb) if not pa.unstable else (pb, pa)
    if axis.grid:
        boundary = 0.5 * (pa.value + pb.value)
        tolerance = "grid (neighbouring allowed values)"
    else:
        boundary = _interpolate(stable, unstable)
        tolerance = f"rtol {rtol:g}"
    confirmations: tuple[Confirmation, ...] = ()
    agrees = None
    if confirm:
        confirmations = tuple(
            _confirm(source, overrides, param, v, confirm_duration, axis)
            for v in _confirm_values(stable.value, unstable.value, axis)
        )
        agrees = (not confirmations[0].lost) and confirmations[1].lost
    return Margin(
        scenario=base.name,
        param=param,
        range=(lo, hi),
        found=True,
        scan=scan,
        boundary=boundary,
        bracket=(pa.value, pb.value),
        bracket_rho=(pa.spectral_radius, pb.spectral_radius),
        stable_side="below" if stable is pa else "above",
        tolerance=tolerance,
        bisections=n,
        critical_mode=unstable.lin.most_dangerous,
        critical_period_s=unstable.lin.period_s,
        confirmations=confirmations,
        agrees=agrees,
        info=info,
    )


def _interpolate(stable: Probe, unstable: Probe) -> float:
    """Where the critical eigenvalue's |lambda| crosses 1, linearly between the bracket's ends.

    At the stable end the critical mode is followed as the eigenvalue nearest the unstable
    end's most dangerous one (rho itself belongs to another, slower mode there). Clipped to
    the bracket."""
    lam_u = unstable.lin.most_dangerous.eigenvalue
    lam_s = complex(stable.lin.eigenvalues[np.argmin(np.abs(stable.lin.eigenvalues - lam_u))])
    ra, rb = abs(lam_s) - 1.0, abs(lam_u) - 1.0
    t = ra / (ra - rb) if ra != rb else 0.5
    return stable.value + min(max(t, 0.0), 1.0) * (unstable.value - stable.value)


def _confirm_values(stable: float, unstable: float, axis: _Axis) -> tuple[float, float]:
    """(just inside, just outside): the bracket's ends on a grid, else CONFIRM_OFFSET beyond
    each end, away from the boundary."""
    if axis.grid:
        return stable, unstable
    sign = 1.0 if unstable > stable else -1.0
    return stable * (1 - sign * CONFIRM_OFFSET), unstable * (1 + sign * CONFIRM_OFFSET)


def _confirm(
    source: str,
    overrides: Sequence[str],
    param: str,
    value: float,
    duration: float | None,
    axis: _Axis,
) -> Confirmation:
    sim: Simulated = simulate(_at(source, overrides, param, value), duration)
    stab = sim.summary.get("stability")
    lost = sim.outcome in ("diverged", "saturated-oscillation", "growing") or stab in (
        "unstable",
        "diverged",
    )
    return Confirmation(value, sim.status, stab, sim.outcome, bool(lost))
