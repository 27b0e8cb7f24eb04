"""Stability maps of a sweep: verdict and spectral radius over two swept parameters.

`make_map(sweep_dir, x, y)` reads sweep.json and sweep.csv and writes
``map_<x>__<y>.png`` (matplotlib, Agg) beside them:

* left panel: the energy monitor's verdict of every simulated point (categorical colours,
  legend with cell counts); white cells are points not run yet.
* right panel, only when the table holds spectral radii (`dualarm_sim.linearize`): the
  spectral radius rho of the linearized closed loop, colour centred on rho = 1.
* the linearized stability boundary, the rho = 1 contour, drawn on both panels when rho
  takes values on both sides of 1. It is interpolated from the swept points (linearly in the
  plotted coordinates: log10 on log axes), so it is only as fine as the grid. Nothing else is
  drawn as a boundary: no analytic stability limit is computed here, and none is faked.

Axes: log axes of the grid are drawn on a log scale; a list axis is drawn as evenly spaced
categories (so the rho = 1 contour is drawn only between two range axes).

More than two swept axes (full factorial): each (x, y) cell aggregates the points that share
its x and y values. ``reduce="worst"`` (default) shows the worst verdict over the other axes
(order `VERDICT_SEVERITY`: certified < consistent < inconclusive < indefinite < violated <
diverged < error) and the largest rho; ``reduce="first"`` slices the table at the other axes' first
grid values. Random samples are drawn as a scatter of every point (the other axes vary
point to point, which the title says). With one swept axis the map is a strip over x.
"""

from __future__ import annotations

import math
import re
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dualarm_sim.sweep.execute import read_table
from dualarm_sim.sweep.grid import cell_text

VERDICT_SEVERITY = (
    "certified", "consistent", "inconclusive", "indefinite", "violated", "diverged", "error",
)  # fmt: skip
VERDICT_COLOURS = {
    "certified": "#2e7d32",
    "consistent": "#9ccc65",
    "inconclusive": "#90a4ae",
    "indefinite": "#fbc02d",
    "violated": "#ef6c00",
    "diverged": "#b71c1c",
    "error": "#6a1b9a",
}
REDUCTIONS = ("worst", "first")


@dataclass(frozen=True)
class _Axis:
    """A grid axis as drawn: plot coordinate t of a value (log10 on log axes, the index of
    a list item), and back."""

    key: str
    kind: str
    labels: tuple[str, ...]  # grid values as table cells
    values: tuple[Any, ...]

    @classmethod
    def from_header(cls, d: dict[str, Any]) -> _Axis:
        return cls(
            d["key"], d["kind"], tuple(cell_text(v) for v in d["values"]), tuple(d["values"])
        )

    @property
    def is_range(self) -> bool:
        return self.kind in ("log", "lin")

    def t(self, cell: str) -> float:
        if not self.is_range:
            return float(self.labels.index(cell))
        v = float(cell)
        return math.log10(v) if self.kind == "log" else v

    def value(self, t: np.ndarray) -> np.ndarray:
        return 10.0**t if self.kind == "log" else t

    def grid_t(self) -> np.ndarray:
        return np.array([self.t(c) for c in self.labels])

    def edges(self) -> np.ndarray:
        """Cell edges (in values) around the grid values: midpoints in t, ends mirrored."""
        t = self.grid_t()
        if t.size == 1:
            half = 0.1 * abs(t[0]) if self.kind == "lin" and t[0] != 0 else 0.5
            return self.value(np.array([t[0] - half, t[0] + half]))
        order = np.argsort(t)
        ts = t[order]
        mid = (ts[1:] + ts[:-1]) / 2
        e = np.concatenate([[ts[0] - (mid[0] - ts[0])], mid, [ts[-1] + (ts[-1] - mid[-1])]])
        return self.value(e)

    def style(self, ax: Any, which: str) -> None:
        set_scale = ax.set_xscale if which == "x" else ax.set_yscale
        set_label = ax.set_xlabel if which == "x" else ax.set_ylabel
        if self.kind == "log":
            set_scale("log")
        if not self.is_range:
            set_ticks = ax.set_xticks if which == "x" else ax.set_yticks
            set_ticks(range(len(self.labels)), self.labels)
        set_label(f"{self.key}{' (log)' if self.kind == 'log' else ''}")


def _file_name(x: str, y: str | None) -> str:
    safe = [re.sub(r"[^A-Za-z0-9._-]", "_", k) for k in (x, y) if k is not None]
    return "map_" + "__".join(safe) + ".png"


def _float(cell: str) -> float:
    try:
        return float(cell)
    except ValueError:
        return math.nan


def _rank(verdict: str) -> int:
    return (
        VERDICT_SEVERITY.index(verdict)
        if verdict in VERDICT_SEVERITY
        else len(VERDICT_SEVERITY) - 1
    )


def _rho_norm(rho: np.ndarray) -> Any:
    """Colour scale centred on rho = 1, each side stretched over its own range (stable rho
    per physics step sit just below 1: 0.997-0.9999 at 1 ms)."""
    from matplotlib.colors import TwoSlopeNorm

    lo, hi = float(np.nanmin(rho)), float(np.nanmax(rho))
    return TwoSlopeNorm(vcenter=1.0, vmin=min(lo, 1.0 - 1e-6), vmax=max(hi, 1.0 + 1e-6))


def _rho_colorbar(fig: Any, mappable: Any, panel: Any) -> None:
    """A colour bar with ticks on both sides of 1 (each side is scaled separately)."""
    norm = mappable.norm
    data = np.ma.filled(np.ma.masked_invalid(mappable.get_array()), np.nan)
    lo, hi = float(np.nanmin(data)), float(np.nanmax(data))
    below = list(np.linspace(norm.vmin, 1.0, 3)[:-1]) if lo < 1.0 else []
    above = list(np.linspace(1.0, norm.vmax, 3)[1:]) if hi > 1.0 else []
    ticks = [*below, 1.0, *above]
    bar = fig.colorbar(mappable, ax=panel, ticks=ticks)
    bar.ax.set_yticklabels([f"{t:.5g}" for t in ticks])
    bar.set_label("rho per physics step (per control period if sampled)")


def _boundary_grid(tx: np.ndarray, ty: np.ndarray, rho: np.ndarray) -> list[np.ndarray]:
    """rho = 1 contour lines of a gridded rho (NaN = unknown), in plot coordinates t."""
    import contourpy

    finite = np.isfinite(rho)
    if finite.sum() < 4 or not (np.nanmin(rho) < 1.0 < np.nanmax(rho)):
        return []
    ox, oy = np.argsort(tx), np.argsort(ty)
    z = np.ma.masked_invalid(rho[np.ix_(oy, ox)])
    gen = contourpy.contour_generator(x=tx[ox], y=ty[oy], z=z)
    return [line for line in gen.lines(1.0) if len(line) >= 2]


def _boundary_scatter(tx: np.ndarray, ty: np.ndarray, rho: np.ndarray) -> list[np.ndarray]:
    """rho = 1 contour lines of scattered rho, linearly interpolated on a triangulation."""
    import contourpy
    from matplotlib.tri import LinearTriInterpolator, Triangulation

    ok = np.isfinite(rho)
    if ok.sum() < 4 or not (np.min(rho[ok]) < 1.0 < np.max(rho[ok])):
        return []
    try:
        tri = Triangulation(tx[ok], ty[ok])
    except (ValueError, RuntimeError):  # collinear points
        return []
    gx = np.linspace(tx[ok].min(), tx[ok].max(), 120)
    gy = np.linspace(ty[ok].min(), ty[ok].max(), 120)
    GX, GY = np.meshgrid(gx, gy)
    z = LinearTriInterpolator(tri, rho[ok])(GX, GY)
    gen = contourpy.contour_generator(x=gx, y=gy, z=np.ma.masked_invalid(np.ma.filled(z, np.nan)))
    return [line for line in gen.lines(1.0) if len(line) >= 2]


def make_map(
    sweep_dir: Path,
    x: str,
    y: str | None = None,
    *,
    reduce: str = "worst",
    out: Path | None = None,
) -> Path:
    """Draw the stability map of `sweep_dir` over grid keys x and y (None: a strip over x);
    returns the PNG path (default ``<sweep_dir>/map_<x>__<y>.png``)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import ListedColormap
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    if reduce not in REDUCTIONS:
        raise ValueError(f"reduce must be one of {', '.join(REDUCTIONS)}, got {reduce!r}")
    sweep_dir = Path(sweep_dir)
    header, rows = read_table(sweep_dir)
    n_run = len(rows)
    axes = {d["key"]: _Axis.from_header(d) for d in header["grid"]}
    for key in (x, y):
        if key is not None and key not in axes:
            raise KeyError(f"{key} is not a swept key (swept: {', '.join(axes)})")
    ax_x = axes[x]
    ax_y = axes[y] if y is not None else _Axis("", "list", ("",), ("",))
    others = [a for k, a in axes.items() if k not in (x, y)]
    random = header["sampling"]["mode"] == "random"
    n_points = header["sampling"]["n_points"]
    note = []
    if random and others:
        note.append(f"scatter of every sample; {', '.join(a.key for a in others)} vary too")
    elif others and reduce == "first":
        rows = [r for r in rows if all(r[a.key] == a.labels[0] for a in others)]
        note.append("slice at " + ", ".join(f"{a.key}={a.labels[0]}" for a in others))
    elif others:
        note.append(f"worst verdict, largest rho over {', '.join(a.key for a in others)}")

    def y_cell(r: dict[str, str]) -> str:
        return r[y] if y is not None else ""

    verdicts = [r["verdict"] for r in rows]
    rho_all = np.array([_float(r.get("spectral_radius", "")) for r in rows])
    has_rho = bool(np.isfinite(rho_all).any())
    ncols = 2 if has_rho else 1
    fig, panels = plt.subplots(1, ncols, figsize=(6.4 * ncols + 1.6, 5.2), squeeze=False)
    p_v = panels[0, 0]
    p_r = panels[0, 1] if has_rho else None
    cmap = ListedColormap([VERDICT_COLOURS[v] for v in VERDICT_SEVERITY]).with_extremes(bad="white")
    lines: list[np.ndarray] = []
    if random:
        tx = np.array([ax_x.t(r[x]) for r in rows])
        ty = np.array([ax_y.t(y_cell(r)) for r in rows])
        colours = [VERDICT_COLOURS.get(v, VERDICT_COLOURS["error"]) for v in verdicts]
        p_v.scatter(ax_x.value(tx), ax_y.value(ty), c=colours, s=28, edgecolors="k", linewidths=0.3)
        shown = Counter(verdicts)
        if p_r is not None:
            sc = p_r.scatter(
                ax_x.value(tx), ax_y.value(ty), c=rho_all, cmap="RdYlGn_r",
                norm=_rho_norm(rho_all), s=28, edgecolors="k", linewidths=0.3,
            )  # fmt: skip
            _rho_colorbar(fig, sc, p_r)
        if ax_x.is_range and ax_y.is_range and y is not None:
            lines = _boundary_scatter(tx, ty, rho_all)
    else:
        nx, ny = len(ax_x.labels), len(ax_y.labels)
        rank = np.full((ny, nx), -1)
        rho = np.full((ny, nx), np.nan)
        for r, rh in zip(rows, rho_all, strict=True):
            i, j = ax_y.labels.index(y_cell(r)), ax_x.labels.index(r[x])
            rank[i, j] = max(rank[i, j], _rank(r["verdict"]))
            if np.isfinite(rh):
                rho[i, j] = rh if np.isnan(rho[i, j]) else max(rho[i, j], rh)
        p_v.pcolormesh(
            ax_x.edges(), ax_y.edges(), np.ma.masked_less(rank, 0), cmap=cmap,
            vmin=-0.5, vmax=len(VERDICT_SEVERITY) - 0.5, edgecolors="w", linewidth=0.3,
        )  # fmt: skip
        shown = Counter(VERDICT_SEVERITY[k] for k in rank.ravel() if k >= 0)
        if p_r is not None:
            mesh = p_r.pcolormesh(
                ax_x.edges(), ax_y.edges(), np.ma.masked_invalid(rho), cmap="RdYlGn_r",
                norm=_rho_norm(rho), edgecolors="w", linewidth=0.3,
            )  # fmt: skip
            _rho_colorbar(fig, mesh, p_r)
        if ax_x.is_range and ax_y.is_range and y is not None:
            lines = _boundary_grid(ax_x.grid_t(), ax_y.grid_t(), rho)
    for panel in [p for p in (p_v, p_r) if p is not None]:
        for k, line in enumerate(lines):
            panel.plot(
                ax_x.value(line[:, 0]), ax_y.value(line[:, 1]), "k-", linewidth=1.6,
                label="rho = 1 (linearized)" if k == 0 else None,
            )  # fmt: skip
        ax_x.style(panel, "x")
        if y is not None:
            ax_y.style(panel, "y")
        else:
            panel.set_yticks([])
    handles = [
        Patch(facecolor=VERDICT_COLOURS[v], label=f"{v} ({shown[v]})")
        for v in VERDICT_SEVERITY
        if shown.get(v)
    ]
    if lines:
        handles.append(Line2D([], [], color="k", label="rho = 1 (linearized)"))
    p_v.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    p_v.set_title("energy-monitor verdict", fontsize=10)
    if p_r is not None:
        p_r.set_title("linearized closed loop: spectral radius", fontsize=10)
    else:
        note.append("no spectral radius in the table (dualarm_sim.linearize): no rho = 1 boundary")
    note.insert(0, f"{n_run} of {n_points} points run")
    title = f"{header['scenario']}: {x}" + (f" x {y}" if y is not None else "")
    fig.suptitle(title + "\n" + "; ".join(note), fontsize=10)
    fig.tight_layout()
    path = Path(out) if out is not None else sweep_dir / _file_name(x, y)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def default_pairs(keys: Sequence[str]) -> list[tuple[str, str | None]]:
    """The map drawn when none is asked for: the first two grid keys (or the only one)."""
    return [(keys[0], keys[1] if len(keys) > 1 else None)]


def make_maps(
    sweep_dir: Path, pairs: Sequence[tuple[str, str | None]], *, reduce: str = "worst"
) -> list[Path]:
    """`make_map` for each (x, y) pair."""
    return [make_map(sweep_dir, x, y, reduce=reduce) for x, y in pairs]
