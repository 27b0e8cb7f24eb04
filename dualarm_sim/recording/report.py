"""`make_report`: a static PNG of a run that a control engineer reads at a glance (Agg).

Drawn from `ReportData` (report_data.py): bounded data that `dualarm run` accumulates from the
recorder's blocks while the run goes (`write_report`, no re-read of the MCAP), or that
`make_report` streams from a run's MCAP (``dualarm report``; a killed run's file too). Every
series is kept per time bucket (first, last, min, max: `Envelope`) in at most ~2000 buckets,
so a 10-minute run costs the same memory and drawing time as a 10-s one; a run with fewer
states than buckets keeps every sample, and wider buckets draw what the full-resolution line
draws at the figure's width (extremes stay). The verdict and the audit statistics come from
``summary.json`` (the monitor's, never recomputed here). From the top:

* header: verdict (coloured), ``stability`` and ``audited_fraction`` when the summary has them
  ("n/a" otherwise), V0 -> V_end, max dV/dt, the audit's relative residual against its
  tolerance, saturated steps, first violation; the title gives the step count of summary.json
  (physics steps; the MCAP holds one more row, the initial state).
* V relative to its final value, ``V - V_end`` [J] (PF's V contains ``-F*^T p_g`` and ends
  negative; the offset is a label, V itself is not redefined), with the kinetic part.
* dV/dt measured against the predicted dissipation, plus every booked power term that is not
  zero throughout [W]; the y range is that of the audited samples (a setpoint jump books
  thousands of W in one step and is marked instead).
* the power-balance residual on audited samples only, relative: ``|residual| / rms(scale)``
  with scale = |dVdt_predicted| + |P_known| + |dKdt| over the audited steps (the reference
  of the audit's ``audit_residual_rel_rms``), log axis, with the tolerance; when it spans
  more than RESIDUAL_DECADES decades the view starts at a power of two (in W) at least that
  far below its top, and says how many samples lie below (an exact count).
* sensed force x/y/z (and, pale, what the law saw when that differs: sampling, sensor chain)
  and the internal force [N], with the desired force F_d and the analytic
  steady force F* = kf/(1+kf) F_d (THEORY section 4) for PF; sensed torque [N m]; pose errors.

Vertical markers on every time panel: setpoint jumps (where ``P_setpoint`` != 0; the first in
each bucket), PF force steps (from the resolved scenario), the first violation (from the
summary).

The layout is fixed (computed once from the panel count, no constrained layout): drawing is
the part of the cost that does not grow with the run.
"""

from __future__ import annotations

import json
import textwrap
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.ticker import LogFormatter, NullFormatter

from .mcap_read import RecordedRun
from .report_data import RESIDUAL, ReportData

VERDICT_COLOURS = {
    "certified": "#2e7d32",
    "consistent": "#558b2f",
    "inconclusive": "#607d8b",
    "indefinite": "#f9a825",
    "violated": "#ef6c00",
    "diverged": "#b71c1c",
}
BOOKED_TERMS = (
    "P_joint_damping", "P_saturation", "P_follower_damping", "P_injected", "P_sampling",
    "P_ref", "P_constraint",
)  # fmt: skip
"""Booked power terms drawn in the dV/dt panel (P_setpoint is marked, not drawn)."""
XYZ_COLOURS = ("#d62728", "#2ca02c", "#1f77b4")  # x red, y green, z blue (as world axes)
RESIDUAL_DECADES = 10  # decades of relative residual shown below the top of the panel
AUDITED_TITLE = "power-balance residual, audited samples only"


@dataclass(frozen=True)
class Marker:
    """A vertical marker: time [s], legend label, colour, line style."""

    t_s: float
    label: str
    colour: str
    style: str


def _fmt(value: Any, spec: str = ".3g", unit: str = "") -> str:
    if value is None:
        return "n/a"
    if isinstance(value, int | float):
        return f"{value:{spec}}{unit}"
    return str(value)


def load_summary(mcap_path: Path) -> dict[str, Any] | None:
    """summary.json beside the MCAP, or None (a killed run has none)."""
    path = mcap_path.with_name("summary.json")
    if not path.is_file():
        return None
    try:
        out = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return out if isinstance(out, dict) else None


def physics_steps(run: ReportData, summary: dict[str, Any] | None) -> int:
    """Physics steps of the run: summary.json's ``steps``; without a summary, the recorded
    rows minus the initial state (rows are the states t_0 .. t_N of N steps)."""
    if summary is not None and isinstance(summary.get("steps"), int):
        return int(summary["steps"])
    return max(run.n_steps - 1, 0)


def _scenario(run: ReportData) -> dict[str, Any]:
    assert run.header is not None
    try:
        return tomllib.loads(run.header.metadata.get("scenario_toml", ""))
    except tomllib.TOMLDecodeError:
        return {}


def force_reference(
    controller: dict[str, Any], model: dict[str, Any], targets: dict[str, Any], t: np.ndarray
) -> tuple[np.ndarray, np.ndarray | None] | None:
    """PF's desired force F_d(t) and steady force F*(t) = kf/(1+kf) F_d [N] along the load
    axis, each shape (n,); None if the strategy is not PF. F* is None when kf differs between
    axes (then F* along the load axis depends on the pose)."""
    if controller.get("strategy") != "pf":
        return None
    if controller.get("force_from_targets"):
        F0 = float(model.get("ks", np.nan)) * float(targets.get("squeeze", np.nan))
    else:
        F0 = float(controller.get("force_desired", np.nan))
    F_d = np.full(t.shape, F0)
    for step in sorted(controller.get("force_steps", []), key=lambda s: s["t"]):
        F_d[t >= float(step["t"])] = float(step["force"])
    kf = np.atleast_1d(np.asarray(controller.get("kf", np.nan), dtype=float))
    if not np.all(kf == kf[0]):
        return F_d, None
    return F_d, kf[0] / (1.0 + kf[0]) * F_d


def markers(run: ReportData, summary: dict[str, Any] | None) -> list[Marker]:
    """Setpoint jumps, PF force steps and the first violation, in time order."""
    out: list[Marker] = []
    for t in run.setpoint_jumps_s():
        out.append(Marker(float(t), "setpoint jump", "#6a1b9a", "--"))
    controller = _scenario(run).get("controller", {})
    if controller.get("strategy") == "pf":
        for step in controller.get("force_steps", []):
            out.append(Marker(float(step["t"]), "F_d step", "#00838f", ":"))
    if summary is not None:
        first, in_hold = _first_violation(summary)
        if first is not None:
            out.append(Marker(first, "first violation", "#c62828", "-"))
        if in_hold is not None:
            out.append(Marker(in_hold, IN_HOLD_LABEL, "#9e9e9e", ":"))
    return sorted(out, key=lambda m: m.t_s)


IN_HOLD_LABEL = "first in-hold dV/dt > 0 (not judged)"


def _first_violation(summary: dict[str, Any]) -> tuple[float | None, float | None]:
    """(the first violation the verdict judges, the first in-hold rise it only reports) [s].

    Continuous mode judges dV/dt at every audited step (``first_violation_s``). Sampled mode
    judges V over each control period (``discrete_first_increase_s``, THEORY 8); a rise of
    dV/dt inside a hold interval (``first_violation_s`` there) is reported, not judged."""
    first = summary.get("first_violation_s")
    first = None if first is None else float(first)
    if summary.get("mode") != "sampled":
        return first, None
    per_period = summary.get("discrete_first_increase_s")
    return (None if per_period is None else float(per_period)), first


def _data(run: ReportData | RecordedRun) -> ReportData:
    return ReportData.from_run(run) if isinstance(run, RecordedRun) else run


def relative_residual(run: ReportData | RecordedRun) -> tuple[np.ndarray, np.ndarray, float]:
    """Audited samples' times [s], |residual| / rms(scale) [-] there, and rms(scale) [W].

    scale = |dVdt_predicted| + |P_known| + |dKdt| (monitor/verdict.py: the power flows the
    audit explains); the rms is over the audited samples, as in ``audit_residual_rel_rms``.
    The samples are every audited state while the run has fewer states than the envelope's
    buckets, else each bucket's smallest and largest (`ReportData.residual_dots`).
    """
    data = _data(run)
    t, res = data.residual_dots()
    ref = data.audit_reference()
    rel = res / ref if ref > 0 else np.full(res.size, np.nan)
    return t, rel, ref


def header_lines(summary: dict[str, Any] | None) -> tuple[str, str, list[str]]:
    """Header text: (verdict line, its colour, detail lines)."""
    if summary is None:
        return "verdict: n/a (no summary.json beside the MCAP)", "#424242", []
    verdict = str(summary.get("verdict", "n/a"))
    stability = summary.get("stability")
    if isinstance(stability, dict):  # issue 12 may make it a record; show its answer
        stability = stability.get("answer", stability.get("verdict", json.dumps(stability)))
    lines = [
        f"V0 -> V_end: {_fmt(summary.get('V0'))} -> {_fmt(summary.get('V_end'))} J    "
        f"max dV/dt: {_fmt(summary.get('max_dVdt'))} W    "
        f"first violation: {_fmt(_first_violation(summary)[0], '.4g', ' s')}"
        + (
            f" (per period; first in-hold dV/dt > 0, not judged: "
            f"{_fmt(summary.get('first_violation_s'), '.4g', ' s')})"
            if summary.get("mode") == "sampled"
            else ""
        ),
        f"audit residual (rel. rms): {_fmt(summary.get('audit_residual_rel_rms'))} "
        f"vs tolerance {_fmt(summary.get('audit_tolerance'))}    "
        f"audited fraction: {_fmt(summary.get('audited_fraction'))}    "
        f"saturated steps: {_fmt(summary.get('saturated_steps'), 'd')}",
    ]
    first = f"verdict: {verdict}    stability: {_fmt(stability)}"
    return first, VERDICT_COLOURS.get(verdict, "#424242"), lines


def _draw_markers(ax: Axes, marks: list[Marker], *, legend: bool) -> None:
    seen: set[str] = set()
    for m in marks:
        label = m.label if legend and m.label not in seen else None
        seen.add(m.label)
        ax.axvline(m.t_s, color=m.colour, ls=m.style, lw=1.0, alpha=0.8, label=label)


def _ylim_from(ax: Axes, lows: list[float], highs: list[float]) -> None:
    """Fit the y range to these finite extremes (5 % margin), ignoring what else is drawn."""
    lows = [v for v in lows if np.isfinite(v)]
    highs = [v for v in highs if np.isfinite(v)]
    if not lows or not highs:
        return
    lo, hi = min(lows), max(highs)
    pad = 0.05 * (hi - lo) if hi > lo else max(abs(hi), 1e-12) * 0.05
    ax.set_ylim(lo - pad, hi + pad)


def make_report(
    mcap_path: str | Path, png_path: str | Path, *, summary: dict[str, Any] | None = None
) -> Path:
    """Write the report figure of the run in `mcap_path` to `png_path`; returns `png_path`.

    The MCAP is streamed (`ReportData.from_mcap`: bounded memory, a killed run's file too).
    `summary` defaults to the summary.json beside the MCAP (absent: the header says n/a).
    """
    mcap_path = Path(mcap_path)
    data = ReportData.from_mcap(mcap_path)
    if summary is None:
        summary = load_summary(mcap_path)
    return write_report(data, png_path, summary=summary)


def write_report(data: ReportData, png_path: str | Path, *, summary: dict[str, Any] | None) -> Path:
    """Write the report figure of `data` (e.g. the sink `dualarm run` fed) to `png_path`."""
    fig = draw_report(data, summary)
    png_path = Path(png_path)
    png_path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png_path, dpi=DPI, pil_kwargs=PNG_OPTIONS)
    return png_path


# Fixed layout [inches]: header on top, then one band per panel (title + axes), x label below;
# the right margin holds the legends (and the pose panel's right-hand axis).
FIG_WIDTH, HEAD_H, PANEL_H, AXES_H, FOOT_H = 12.0, 1.15, 2.25, 1.8, 0.45
LEFT, RIGHT = 0.85, 3.5
DPI = 100
TITLE_Y = 1.02  # panel titles at a fixed height (axes fraction): no per-draw title placement
PNG_OPTIONS = {"compress_level": 1}  # zlib level 1: a few % larger file, ~5x faster to write


def draw_report(run: ReportData | RecordedRun, summary: dict[str, Any] | None) -> Figure:
    """The report figure (not saved); axes carry a title, an x and a y label with units."""
    data = _data(run)
    scenario = _scenario(data)
    marks = markers(data, summary)
    drawers = [
        d
        for d in (_panel_V, _panel_power, _panel_residual, _panel_force, _panel_torque, _panel_pose)
        if d(data, None, scenario, summary)
    ]
    n = max(len(drawers), 1)
    height = HEAD_H + PANEL_H * n + FOOT_H
    fig = Figure(figsize=(FIG_WIDTH, height))
    FigureCanvasAgg(fig)
    axes: list[Axes] = []
    for k in range(n):
        bottom = FOOT_H + PANEL_H * (n - 1 - k)
        rect = (LEFT / FIG_WIDTH, bottom / height, 1 - (LEFT + RIGHT) / FIG_WIDTH, AXES_H / height)
        axes.append(fig.add_axes(rect, sharex=axes[0] if axes else None))
    for k, (ax, draw) in enumerate(zip(axes, drawers, strict=False)):
        draw(data, ax, scenario, summary)
        _draw_markers(ax, marks, legend=k == 0)
        ax.grid(True, alpha=0.3)
        x_legend = 1.1 if draw is _panel_pose else 1.005  # clear of the right-hand axis
        ax.legend(loc="upper left", bbox_to_anchor=(x_legend, 1.0), fontsize=8, frameon=False)
        ax.set_xlabel("")
        if k < n - 1:
            ax.tick_params(labelbottom=False)
    if not drawers:
        axes[0].text(0.5, 0.5, "no monitor/control fields recorded", ha="center")
        axes[0].set_ylabel("[-]")
    axes[-1].set_xlabel("simulation time [s]")
    t0, t1 = data.t_range_s()
    if data.n_steps:
        axes[-1].set_xlim(t0, t1)

    steps = physics_steps(data, summary)
    state = "INCOMPLETE (recovered from a killed run)" if data.recovered else f"{data.status}"
    assert data.header is not None
    title = (
        f"{data.header.run_name}: {steps} physics steps, {data.sim_time_s:.3f} s simulated, "
        f"recording {state}"
    )
    first, colour, lines = header_lines(summary)

    def y_of(inches_from_top: float) -> float:
        return 1.0 - inches_from_top / height

    fig.text(0.01, y_of(0.2), title, fontsize=11, ha="left", va="center")
    fig.text(0.01, y_of(0.5), first, fontsize=15, fontweight="bold", color=colour, va="center")
    for i, line in enumerate(lines):
        fig.text(0.01, y_of(0.8 + 0.22 * i), line, fontsize=10, va="center", family="monospace")
    return fig


# Each panel function returns whether it has data; with ax=None it only checks.


def _title(ax: Axes, text: str) -> None:
    ax.set_title(text, loc="left", fontsize=10, y=TITLE_Y)


def _panel_V(run: ReportData, ax: Axes | None, sc: dict, summary: dict | None) -> bool:
    if not run.has("V"):
        return False
    if ax is None:
        return True
    t, V = run.line("V")
    V_end = run.last("V")
    ax.plot(t, V - V_end, color="#1f77b4", lw=1.2, label=f"V - V_end (V_end = {V_end:.4g} J)")
    if run.has("V_kinetic"):
        ax.plot(*run.line("V_kinetic"), color="#ff7f0e", lw=1.0, label="V_kinetic")
    _title(ax, "Lyapunov function, relative to its final value")
    ax.set_ylabel("V - V_end [J]")
    return True


def _panel_power(run: ReportData, ax: Axes | None, sc: dict, summary: dict | None) -> bool:
    if not run.has("dVdt"):
        return False
    if ax is None:
        return True
    lows: list[float] = []
    highs: list[float] = []
    styles = [("dVdt", "dV/dt measured", "#000000", 1.4, "-")]
    styles.append(("dVdt_predicted", "predicted dissipation", "#e377c2", 1.2, "--"))
    term_colours = (
        "#8c564b", "#17becf", "#bcbd22", "#9467bd", "#ff7f0e", "#2ca02c", "#7f7f7f",
    )  # fmt: skip  # none red: markers
    styles += [(n, n, c, 1.0, "-") for n, c in zip(BOOKED_TERMS, term_colours, strict=True)]
    zero = []
    for name, label, colour, lw, ls in styles:
        if not run.has(name):
            continue
        i = run.index[name]
        if name in BOOKED_TERMS and not run.nonzero[i]:
            zero.append(name)
            continue
        ax.plot(*run.line(name), color=colour, lw=lw, ls=ls, label=label)
        # the y range: audited samples (all samples when none is audited)
        lo, hi = (run.audited_min, run.audited_max) if run.any_audited else (
            run.finite_min, run.finite_max)  # fmt: skip
        lows.append(float(lo[i]))
        highs.append(float(hi[i]))
    if zero:
        label = textwrap.fill("zero throughout: " + ", ".join(z[2:] for z in zero), 48)
        ax.plot([], [], " ", label=label)
    _ylim_from(ax, lows, highs)
    _title(ax, "dV/dt: measured vs predicted + booked terms")
    ax.set_ylabel("power [W]")
    return True


def _panel_residual(run: ReportData, ax: Axes | None, sc: dict, summary: dict | None) -> bool:
    if not run.has(RESIDUAL):
        return False
    if ax is None:
        return True
    t_a, rel, ref = relative_residual(run)
    ax.semilogy(t_a, rel, ".", ms=1.5, color="#1f77b4", label="|residual| / rms(scale)")
    # plain "1e-05" labels: the default 10^x ones build matplotlib's mathtext parser (~0.3 s)
    ax.yaxis.set_major_formatter(LogFormatter(labelOnlyBase=True))
    ax.yaxis.set_minor_formatter(NullFormatter())
    tol = summary.get("audit_tolerance") if summary is not None else None
    if tol is not None:
        ax.axhline(float(tol), color="#c62828", lw=1.2, label=f"tolerance (rms) {tol:g}")
    if rel.size and np.isfinite(rel).any():
        rms = float(np.sqrt(run.sum_residual2 / run.n_audited)) / ref
        ax.axhline(rms, color="#1f77b4", lw=1.0, ls="--", label=f"rms {rms:.3g}")
        # Round-off residuals (1e-25 before a first motion) would stretch the log axis over
        # 20 decades; the view starts at the power of two [W] at least RESIDUAL_DECADES below
        # the larger of tolerance and max (so the samples below it are counted exactly).
        top = max(float(np.nanmax(rel)), float(tol) if tol is not None else 0.0)
        _, e = np.frexp(top * ref * 10.0**-RESIDUAL_DECADES)  # in [2^(e-1), 2^e)
        n_below = run.residuals_below(int(e) - 1)
        if n_below:
            bottom = float(np.ldexp(1.0, int(e) - 1)) / ref
            ax.set_ylim(bottom, top * 3.0)
            ax.plot([], [], " ", label=f"{n_below} samples below {bottom:.0e} (off scale)")
    _title(ax, f"{AUDITED_TITLE} ({run.n_audited} of {run.n_steps}); rms(scale) = {ref:.3g} W")
    ax.set_ylabel("relative residual [-]")
    return True


def _panel_force(run: ReportData, ax: Axes | None, sc: dict, summary: dict | None) -> bool:
    has_f = run.has("sensor_force 0")
    has_i = run.has("internal_force")
    if not (has_f or has_i):
        return False
    if ax is None:
        return True
    if has_f:
        for i, axis in enumerate("xyz"):
            ax.plot(*run.line(f"sensor_force {i}"), color=XYZ_COLOURS[i], lw=0.9,
                    label=f"F_s {axis}")  # fmt: skip
    if has_f and run.has("sensor_wrench_seen 0") and run.seen_differs:
        # a sensor chain or sampling: draw what the law saw
        for i, axis in enumerate("xyz"):
            ax.plot(*run.line(f"sensor_wrench_seen {i}"), color=XYZ_COLOURS[i], lw=0.6,
                    alpha=0.45, label=f"seen by the law {axis}")  # fmt: skip
    if has_i:
        ax.plot(*run.line("internal_force"), color="#000000", lw=1.3,
                label="internal force (along the load)")  # fmt: skip
    t, _ = run.line("sensor_force 0" if has_f else "internal_force")
    ref = force_reference(sc.get("controller", {}), sc.get("model", {}), sc.get("targets", {}), t)
    if ref is not None:
        F_d, F_star = ref
        ax.plot(t, F_d, color="#00838f", lw=1.2, ls="--", label="F_d desired")
        if F_star is not None:
            ax.plot(t, F_star, color="#ff6f00", lw=1.6, ls=":", label="F* = kf/(1+kf) F_d")
    _title(ax, "sensed force (true spring force F_s, world frame)")
    ax.set_ylabel("force [N]")
    return True


def _panel_torque(run: ReportData, ax: Axes | None, sc: dict, summary: dict | None) -> bool:
    if not run.has("sensor_torque 0"):
        return False
    if ax is None:
        return True
    for i, axis in enumerate("xyz"):
        ax.plot(*run.line(f"sensor_torque {i}"), color=XYZ_COLOURS[i], lw=0.9,
                label=f"M_s {axis}")  # fmt: skip
    _title(ax, "sensed torque (world frame)")
    ax.set_ylabel("torque [N m]")
    return True


def _panel_pose(run: ReportData, ax: Axes | None, sc: dict, summary: dict | None) -> bool:
    arms = [a for a in ("leader", "follower") if run.has(f"pose_error_{a} pos")]
    if not arms:
        return False
    if ax is None:
        return True
    rot = ax.twinx()
    colours = {"leader": "#1f77b4", "follower": "#ff7f0e"}
    for arm in arms:
        ax.plot(*run.line(f"pose_error_{arm} pos"), color=colours[arm], lw=1.1,
                label=f"{arm} |position error| [m]")  # fmt: skip
        if run.has(f"pose_error_{arm} rot"):
            rot.plot(*run.line(f"pose_error_{arm} rot"), color=colours[arm], lw=0.9, ls=":",
                     label=f"{arm} |rotation error| [rad] (right)")  # fmt: skip
            ax.plot([], [], color=colours[arm], lw=0.9, ls=":",
                    label=f"{arm} |rotation error| [rad] (right)")  # fmt: skip
    _title(ax, "tool pose errors")
    ax.set_ylabel("position error [m]")
    rot.set_ylabel("rotation error [rad]")
    return True
