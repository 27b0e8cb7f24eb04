"""Sweep grids: ``--grid`` axes, the full factorial and seeded random samples.

An axis is one scenario key and the values it takes::

    controller.kf=0.5:50:log10     10 log-spaced values from 0.5 to 50 (both included)
    model.timestep=1e-4:1e-3:lin4  4 evenly spaced values
    model.integrator=Euler,RK4     a list; each item is a TOML value, else a bare string

Range values are rounded to 12 significant digits (so 0.1:0.3:lin3 gives 0.2, not
0.20000000000000001) and the ends are exactly ``lo`` and ``hi``. Lists may hold TOML arrays
(``controller.kp=[500,500,1000],[1000,1000,2000]``): commas inside brackets do not split.

A point is one combination of axis values, with an integer id: its index in the full
factorial (C order: the last ``--grid`` varies fastest), or its draw number when sampling.
``sample_points`` draws each coordinate independently: log-uniform on log axes, uniform on
lin axes (the axis' N is then unused), uniformly among the items of a list axis. The draws
depend only on the axes and the seed.
"""

from __future__ import annotations

import itertools
import json
import math
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from dualarm_sim.scenario import ScenarioError

SIG_DIGITS = 12
KINDS = ("log", "lin", "list")
GRID_SYNTAX = "KEY=LO:HI:logN, KEY=LO:HI:linN or KEY=V1,V2,... (e.g. model.ks=1e3:1e7:log9)"


class GridError(ScenarioError):
    """A malformed ``--grid`` (field "--grid"); one-line message naming the axis."""

    def __init__(self, text: str, why: str) -> None:
        super().__init__("--grid", f"--grid {text}: {why}")


def toml_value(v: Any) -> str:
    """A scenario value as one line of TOML (floats round-trip exactly)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            raise ValueError(f"non-finite value {v!r}")
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, list | tuple):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k} = {toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(f"cannot write {type(v).__name__} as TOML")


def cell_text(v: Any) -> str:
    """A value as a table cell: strings bare, everything else as TOML."""
    return v if isinstance(v, str) else toml_value(v)


def _round(x: float) -> float:
    return float(f"{x:.{SIG_DIGITS}g}")


def _number(text: str, where: str, spec: str) -> float:
    try:
        value = float(text.strip())
    except ValueError:
        raise GridError(spec, f"{where} {text.strip()!r} is not a number") from None
    if not math.isfinite(value):
        raise GridError(spec, f"{where} {text.strip()!r} is not finite")
    return value


def _split_items(text: str) -> list[str]:
    """Split on top-level commas (not inside [], {} or quotes)."""
    items, depth, quote, start = [], 0, "", 0
    for i, ch in enumerate(text):
        if quote:
            quote = "" if ch == quote else quote
        elif ch in "\"'":
            quote = ch
        elif ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
        elif ch == "," and depth == 0:
            items.append(text[start:i])
            start = i + 1
    items.append(text[start:])
    return [item.strip() for item in items]


def _item(text: str) -> Any:
    """A list item: a TOML value, else a bare string (as ``--set`` reads values)."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


@dataclass(frozen=True)
class GridAxis:
    """One swept scenario key. kind "log"/"lin": ``n`` values from ``lo`` to ``hi``; kind
    "list": the given ``values``. ``values`` always holds the axis' grid values."""

    key: str
    kind: str
    values: tuple[Any, ...]
    lo: float | None = None
    hi: float | None = None
    n: int | None = None

    @property
    def is_range(self) -> bool:
        return self.kind in ("log", "lin")

    @property
    def text(self) -> str:
        """The canonical ``--grid`` text of this axis."""
        if self.is_range:
            return f"{self.key}={self.lo!r}:{self.hi!r}:{self.kind}{self.n}"
        return f"{self.key}=" + ",".join(toml_value(v) for v in self.values)

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"key": self.key, "kind": self.kind, "text": self.text}
        if self.is_range:
            out.update(lo=self.lo, hi=self.hi, n=self.n)
        out["values"] = list(self.values)
        return out


def parse_grid(text: str) -> GridAxis:
    """Parse one ``--grid`` argument; raises GridError (one line) if it is malformed."""
    key, sep, spec = text.partition("=")
    key, spec = key.strip(), spec.strip()
    parts = key.split(".")
    if not sep or len(parts) < 2 or not all(p.strip() == p and p for p in parts):
        raise GridError(text, f"expected {GRID_SYNTAX}")
    if not spec:
        raise GridError(text, f"no values after '='; expected {GRID_SYNTAX}")
    if ":" in spec and not spec.startswith(("[", "{", '"', "'")):
        fields = spec.split(":")
        kind = fields[-1].strip()[:3] if len(fields) == 3 else ""
        if kind not in ("log", "lin"):
            raise GridError(
                text, f"a range must be LO:HI:logN or LO:HI:linN; expected {GRID_SYNTAX}"
            )
        count = fields[2].strip()[3:]
        if not (count.isdigit() and int(count) >= 1):
            raise GridError(text, f"the number of values {count!r} must be an integer >= 1")
        n = int(count)
        lo = _number(fields[0], "LO", text)
        hi = _number(fields[1], "HI", text)
        if n > 1 and lo == hi:
            raise GridError(text, f"LO and HI are equal; {n} values would repeat one point")
        if kind == "log":
            if not (lo > 0 and hi > 0):
                raise GridError(text, "a log range needs LO > 0 and HI > 0")
            ratio = hi / lo
            values = [lo * ratio ** (i / (n - 1)) if n > 1 else lo for i in range(n)]
        else:
            values = [lo + (hi - lo) * i / (n - 1) if n > 1 else lo for i in range(n)]
        values = [_round(v) for v in values]
        values[0] = lo
        if n > 1:
            values[-1] = hi
        return GridAxis(key=key, kind=kind, values=tuple(values), lo=lo, hi=hi, n=n)
    items = _split_items(spec)
    if any(not item for item in items):
        raise GridError(text, "empty item in the list")
    values = [_item(item) for item in items]
    shown = [toml_value(v) for v in values]
    if len(set(shown)) != len(shown):
        raise GridError(text, "the list repeats a value")
    return GridAxis(key=key, kind="list", values=tuple(values))


def parse_grids(texts: Sequence[str]) -> list[GridAxis]:
    """Parse every ``--grid``; refuses none, and two axes on one key."""
    if not texts:
        raise ScenarioError("--grid", f"--grid: give at least one axis, {GRID_SYNTAX}")
    axes = [parse_grid(t) for t in texts]
    seen: set[str] = set()
    for axis in axes:
        if axis.key in seen:
            raise ScenarioError("--grid", f"--grid {axis.key}: the key is swept twice")
        seen.add(axis.key)
    return axes


@dataclass(frozen=True)
class Point:
    """One point of a sweep: its id and the value of every axis (in axis order)."""

    id: int
    values: tuple[Any, ...]

    def overrides(self, axes: Sequence[GridAxis]) -> list[str]:
        """The ``--set`` strings that make this point from the base scenario."""
        return [f"{a.key}={toml_value(v)}" for a, v in zip(axes, self.values, strict=True)]

    def cells(self, axes: Sequence[GridAxis]) -> dict[str, str]:
        """The point's axis values as table cells, by key."""
        return {a.key: cell_text(v) for a, v in zip(axes, self.values, strict=True)}


def factorial_points(axes: Sequence[GridAxis]) -> list[Point]:
    """Every combination of axis values; ids in C order (the last axis varies fastest)."""
    combos = itertools.product(*(a.values for a in axes))
    return [Point(id=i, values=tuple(c)) for i, c in enumerate(combos)]


def factorial_size(axes: Sequence[GridAxis]) -> int:
    return math.prod(len(a.values) for a in axes)


def sample_points(axes: Sequence[GridAxis], n: int, seed: int) -> list[Point]:
    """``n`` random points, reproducible from ``seed`` (see the module docstring)."""
    if n < 1:
        raise ScenarioError("--samples", f"--samples: must be an integer >= 1, got {n}")
    if seed < 0:
        raise ScenarioError("--seed", f"--seed: must be an integer >= 0, got {seed}")
    rng = np.random.default_rng(seed)
    columns: list[list[Any]] = []
    for axis in axes:
        if axis.kind == "log":
            assert axis.lo is not None and axis.hi is not None  # a ranged axis has both ends
            lo, hi = math.log(axis.lo), math.log(axis.hi)
            columns.append([_round(math.exp(x)) for x in rng.uniform(lo, hi, size=n)])
        elif axis.kind == "lin":
            assert axis.lo is not None and axis.hi is not None
            columns.append([_round(float(x)) for x in rng.uniform(axis.lo, axis.hi, size=n)])
        else:
            picks = rng.integers(0, len(axis.values), size=n)
            columns.append([axis.values[int(i)] for i in picks])
    return [Point(id=i, values=tuple(col[i] for col in columns)) for i in range(n)]
