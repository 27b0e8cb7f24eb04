"""Stability maps of a sweep: verdict and spectral radius over two swept parameters.

`make_map(sweep_dir, x, y)` reads sweep.json and sweep.csv and writes
``map_<x>__<y>.png`` (matplotlib, Agg) beside them:

* left panel: the energy monitor's verdict of every simulated point (categorical colours,
  legend with cell counts); white cells are points not run yet.
* right panel, only when the table holds spectral radii (`dualarm_sim.linearize`): the
  spectral radius rho of the linearized closed loop on a logarithmic colour scale diverging
  at rho = 1 (`LogDivergingNorm`: log rho, each side stretched over its own range; greens
  below 1, oranges to reds above, so rho = 2 is as visibly unstable as rho = 150).
* the grid points as small dots on both panels (a cell is a point, not an area); axis labels
  with the key's unit; a caption naming the scenario, the --set overrides and the integrator,
  timestep and duration the points ran with.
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

from dualarm_sim.scenario import key_unit
from dualarm_sim.sweep.execute import read_table
from dualarm_sim.sweep.grid import cell_text

VERDICT_SEVERITY = (
    "certified", "consistent", "inconclusive", "indefinite", "violated", "diverged", "error",
)  # fmt: skip
REDUCTIONS = ("worst", "first")


def verdict_colours() -> dict[str, str]:
    """The report's verdict colours (one palette for every picture), plus a point that failed.
    Imported when a map is drawn: recording.report imports matplotlib and the sinks (~1.5 s),
    which the sweep's worker processes never need."""
    from dualarm_sim.recording.report import VERDICT_COLOURS

    return {**VERDICT_COLOURS, "error": "#6a1b9a"}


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
        set_label(axis_label(self.key, log=self.kind == "log"))


def axis_label(key: str, *, log: bool = False) -> str:
    """``model.ks [N/m] (log)``: the key, its unit ([-] if dimensionless), the scale."""
    unit = key_unit(key)
    text = key if unit is None else f"{key} [{unit}]"
    return text + (" (log)" if log else "")


def caption(header: dict[str, Any]) -> str:
    """What the points ran with: scenario, --set overrides, integrator, timestep, duration."""
    import tomllib

    try:
        base = tomllib.loads(header.get("base_scenario_toml", ""))
    except tomllib.TOMLDecodeError:
        base = {}
    model, run = base.get("model", {}), base.get("run", {})
    sets = header.get("sets") or []
    parts = [
        f"scenario {header.get('scenario', '?')}",
        "--set " + " ".join(sets) if sets else "no --set overrides",
        f"integrator {model.get('integrator', '?')}, timestep {model.get('timestep', '?')} s, "
        f"duration {run.get('duration', '?')} s",
    ]
    return "; ".join(parts)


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


RHO_LABEL = "spectral radius rho [-] per physics step (per control period if sampled)"


def _log_diverging(vmin: float, vmax: float) -> tuple[Any, Any]:
    """forward(rho) = log(rho) / |log(vmin)| below 1, log(rho) / log(vmax) above: [-1, 1],
    0 at rho = 1; and its inverse."""
    lo, hi = -math.log(vmin), math.log(vmax)

    def forward(rho: Any) -> Any:
        r = np.log(np.clip(np.asarray(rho, dtype=float), 1e-300, None))
        return np.where(r < 0, r / lo, r / hi)

    def inverse(u: Any) -> Any:
        u = np.asarray(u, dtype=float)
        return np.exp(np.where(u < 0, u * lo, u * hi))

    return forward, inverse


def LogDivergingNorm(vmin: float, vmax: float) -> Any:
    """Colour normalisation of rho: logarithmic, diverging at 1 (maps to 0.5), each side over
    its own range (vmin < 1 < vmax): stable rho per step sit just below 1 (0.997-0.9999 at
    1 ms), unstable ones reach 100 and more. A `matplotlib.colors.FuncNorm` on log rho."""
    from matplotlib.colors import FuncNorm

    return FuncNorm(_log_diverging(vmin, vmax), vmin=vmin, vmax=vmax)


def _rho_norm(rho: np.ndarray) -> Any:
    lo, hi = float(np.nanmin(rho)), float(np.nanmax(rho))
    return LogDivergingNorm(min(lo, 1.0 - 1e-6), max(hi, 1.0 + 1e-6))


def rho_cmap() -> Any:
    """Greens below rho = 1 (dark far from 1), light orange to dark red above: the two sides
    never share a colour, so any rho > 1 reads as unstable."""
    import matplotlib
    from matplotlib.colors import ListedColormap

    stable = matplotlib.colormaps["Greens_r"](np.linspace(0.05, 0.75, 128))
    unstable = matplotlib.colormaps["YlOrRd"](np.linspace(0.3, 1.0, 128))
    return ListedColormap(np.vstack([stable, unstable]), name="rho_diverging").with_extremes(
        bad="white"
    )


def _rho_colorbar(fig: Any, mappable: Any, panel: Any) -> None:
    """A colour bar with ticks on both sides of 1, geometric steps (the scale is log)."""
    norm = mappable.norm
    data = np.ma.filled(np.ma.masked_invalid(mappable.get_array()), np.nan)
    lo, hi = float(np.nanmin(data)), float(np.nanmax(data))
    below = list(np.geomspace(norm.vmin, 1.0, 3)[:-1]) if lo < 1.0 else []
    above = list(np.geomspace(1.0, norm.vmax, 4)[1:]) if hi > 1.0 else []
    ticks = [*below, 1.0, *above]
    bar = fig.colorbar(mappable, ax=panel, ticks=ticks)
    bar.ax.set_yticklabels([f"{t:.5g}" for t in ticks])
    bar.set_label(RHO_LABEL)


def _boundary_grid(tx: np.ndarray, ty: np.ndarray, rho: np.ndarray) -> list[np.ndarray]:
    """rho = 1 contour lines of a gridded rho (NaN = unknown), in plot coordinates t."""
    import contourpy

    finite = np.isfinite(rho)
    if finite.sum() < 4 or not (np.nanmin(rho) < 1.0 < np.nanmax(rho)):
        return []
    ox, oy = np.argsort(tx), np.argsort(ty)
    z = np.ma.masked_invalid(rho[np.ix_(oy, ox)])
    gen = contourpy.contour_generator(x=tx[ox], y=ty[oy], z=z)
    lines: list[np.ndarray] = list(gen.lines(1.0))  # type: ignore[arg-type]  # LineType.Separate
    return [line for line in lines if len(line) >= 2]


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
    lines: list[np.ndarray] = list(gen.lines(1.0))  # type: ignore[arg-type]  # LineType.Separate
    return [line for line in lines if len(line) >= 2]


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
    import matplotlib.pyplot as plt

    fig = draw_map(sweep_dir, x, y, reduce=reduce)
    path = Path(out) if out is not None else Path(sweep_dir) / _file_name(x, y)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def draw_map(sweep_dir: Path, x: str, y: str | None = None, *, reduce: str = "worst") -> Any:
    """The figure of `make_map`, not saved (the caller closes it)."""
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
    palette = verdict_colours()
    cmap = ListedColormap([palette[v] for v in VERDICT_SEVERITY]).with_extremes(bad="white")
    lines: list[np.ndarray] = []
    if random:
        tx = np.array([ax_x.t(r[x]) for r in rows])
        ty = np.array([ax_y.t(y_cell(r)) for r in rows])
        colours = [palette.get(v, palette["error"]) for v in verdicts]
        p_v.scatter(ax_x.value(tx), ax_y.value(ty), c=colours, s=28, edgecolors="k", linewidths=0.3)
        shown = Counter(verdicts)
        if p_r is not None:
            sc = p_r.scatter(
                ax_x.value(tx), ax_y.value(ty), c=rho_all, cmap=rho_cmap(),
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
                ax_x.edges(), ax_y.edges(), np.ma.masked_invalid(rho), cmap=rho_cmap(),
                norm=_rho_norm(rho), edgecolors="w", linewidth=0.3,
            )  # fmt: skip
            _rho_colorbar(fig, mesh, p_r)
        if ax_x.is_range and ax_y.is_range and y is not None:
            lines = _boundary_grid(ax_x.grid_t(), ax_y.grid_t(), rho)
        GX, GY = np.meshgrid(ax_x.value(ax_x.grid_t()), ax_y.value(ax_y.grid_t()))
        for panel in [p for p in (p_v, p_r) if p is not None]:
            panel.plot(GX.ravel(), GY.ravel(), "o", ms=3, mfc="k", mec="w", mew=0.5,
                       label="grid point")  # fmt: skip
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
    handles: list[Any] = [
        Patch(facecolor=palette[v], label=f"{v} ({shown[v]})")
        for v in VERDICT_SEVERITY
        if shown.get(v)
    ]
    if lines:
        handles.append(Line2D([], [], color="k", label="rho = 1 (linearized)"))
    if not random:
        handles.append(
            Line2D([], [], ls="", marker="o", ms=3, mfc="k", mec="w", label="grid point")
        )
    p_v.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    p_v.set_title("energy-monitor verdict", fontsize=10)
    if p_r is not None:
        p_r.set_title("linearized closed loop: spectral radius", fontsize=10)
    else:
        note.append("no spectral radius in the table (dualarm_sim.linearize): no rho = 1 boundary")
    note.insert(0, f"{n_run} of {n_points} points run")
    title = f"{header['scenario']}: {x}" + (f" x {y}" if y is not None else "")
    fig.suptitle(title + "\n" + "; ".join(note), fontsize=10)
    fig.text(0.01, 0.01, caption(header), fontsize=8, ha="left", va="bottom")
    fig.tight_layout(rect=(0, 0.04, 1, 1))
    return fig


def plot_margin(
    param_values: Sequence[float] | np.ndarray,
    rho: Sequence[float] | np.ndarray,
    boundary: float | None = None,
    *,
    param: str,
    log_x: bool = False,
    title: str = "",
    caption_text: str = "",
    out: Path | None = None,
) -> Any:
    """Spectral radius against one parameter, for `dualarm margin`: the figure (saved to `out`
    if given; matplotlib Agg).

    Args:
        param_values: shape (n,), the parameter's values [unit of `param`, `key_unit`].
        rho: shape (n,), spectral radius rho [-] at each value (NaN: not computed).
        boundary: the parameter value where rho crosses 1, drawn as a vertical line; None if
            the search found none.
        param: the scenario key, e.g. ``"model.ks"`` (axis label and unit).
        log_x: log x axis.
        title, caption_text: figure title and the caption under it (scenario, overrides).

    The y axis uses the maps' scale (`LogDivergingNorm`'s forward function): logarithmic,
    rho = 1 in the middle, each side over its own range; rho = 1 is a horizontal line and the
    points are coloured stable (rho < 1) / unstable.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    x = np.asarray(param_values, dtype=float)
    r = np.asarray(rho, dtype=float)
    if x.shape != r.shape or x.ndim != 1:
        raise ValueError(
            f"param_values and rho must be the same 1-D shape, got {x.shape}, {r.shape}"
        )
    fig = Figure(figsize=(7.5, 4.2), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    finite = np.isfinite(r) & (r > 0)
    lo = min(float(r[finite].min()) if finite.any() else 1.0, 1.0 - 1e-6)
    hi = max(float(r[finite].max()) if finite.any() else 1.0, 1.0 + 1e-6)
    forward, inverse = _log_diverging(lo, hi)
    ax.set_yscale("function", functions=(forward, inverse))
    order = np.argsort(x)
    ax.plot(x[order], r[order], "-", color="0.5", lw=1.0, label="rho")
    stable = finite & (r < 1.0)
    ax.plot(x[stable], r[stable], "o", color="#2e7d32", ms=4, label="rho < 1 (stable)")
    ax.plot(x[finite & ~stable], r[finite & ~stable], "o", color="#c62828", ms=4,
            label="rho >= 1 (unstable)")  # fmt: skip
    ax.axhline(1.0, color="k", lw=1.0, ls="--", label="rho = 1")
    if boundary is not None:
        ax.axvline(boundary, color="#6a1b9a", lw=1.4, label=f"boundary {param} = {boundary:.4g}")
    if log_x:
        ax.set_xscale("log")
    ax.set_ylim(lo, hi)
    ax.set_yticks(sorted({lo, *np.geomspace(lo, 1.0, 3)[1:-1], 1.0, *np.geomspace(1.0, hi, 4)[1:]}))
    ax.set_yticklabels([f"{t:.5g}" for t in ax.get_yticks()])
    ax.set_xlabel(axis_label(param, log=log_x))
    ax.set_ylabel("spectral radius rho [-]")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    ax.set_title(title or f"spectral radius against {param}", fontsize=10)
    if caption_text:
        fig.supxlabel(caption_text, fontsize=8, x=0.01, ha="left")
    if out is not None:
        fig.savefig(out, dpi=110)
    return fig


def default_pairs(keys: Sequence[str]) -> list[tuple[str, str | None]]:
    """The map drawn when none is asked for: the first two grid keys (or the only one)."""
    return [(keys[0], keys[1] if len(keys) > 1 else None)]


def make_maps(
    sweep_dir: Path, pairs: Sequence[tuple[str, str | None]], *, reduce: str = "worst"
) -> list[Path]:
    """`make_map` for each (x, y) pair."""
    return [make_map(sweep_dir, x, y, reduce=reduce) for x, y in pairs]
