"""`make_report`: a static PNG summary of a run, made from its MCAP only (matplotlib, Agg).

Panels (each drawn if its fields are recorded): V; dV/dt measured vs predicted; the
power-balance residual; the sensed force (and internal force); the pose-error norms of both
arms, split into the first three components (translation, [m]) and the last three
(orientation, [rad]).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from .mcap_read import RecordedRun, read_run


def _has(run: RecordedRun, topic: str, name: str) -> bool:
    return topic in run.header.topics and any(f == name for f, _ in run.header.topics[topic])


def make_report(mcap_path: str | Path, png_path: str | Path) -> Path:
    """Write the report figure of the run in `mcap_path` to `png_path`; returns `png_path`."""
    run = read_run(mcap_path, recover=True)
    t = run.t_ns * 1e-9
    panels: list[tuple[str, str, list[tuple[str, np.ndarray]]]] = []

    def series(topic: str, names: list[str]) -> list[tuple[str, np.ndarray]]:
        return [(n, run.field(topic, n)) for n in names if _has(run, topic, n)]

    panels.append(("V", "[J]", series("/monitor", ["V", "V_kinetic", "V_potential"])))
    panels.append(
        ("dV/dt: measured vs predicted", "[W]", series("/monitor", ["dVdt", "dVdt_predicted"]))
    )
    panels.append(("power-balance residual", "[W]", series("/monitor", ["residual"])))
    force: list[tuple[str, np.ndarray]] = []
    if _has(run, "/control", "sensor_force"):
        f = run.field("/control", "sensor_force")
        force += [(f"sensor_force[{i}]", f[:, i]) for i in range(f.shape[1])]
    force += series("/control", ["internal_force"])
    panels.append(("sensed force", "[N]", force))
    errors: list[tuple[str, np.ndarray]] = []
    for arm in ("leader", "follower"):
        name = f"pose_error_{arm}"
        if _has(run, "/control", name):
            e = run.field("/control", name)
            e = e[:, None] if e.ndim == 1 else e
            errors.append((f"{arm} |e[0:3]| [m]", np.linalg.norm(e[:, :3], axis=1)))
            if e.shape[1] >= 6:
                errors.append((f"{arm} |e[3:6]| [rad]", np.linalg.norm(e[:, 3:6], axis=1)))
    panels.append(("pose errors", "[m] / [rad]", errors))
    panels = [p for p in panels if p[2]]

    fig = Figure(figsize=(11, 2.3 * max(len(panels), 1) + 0.8), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(max(len(panels), 1), 1, sharex=True, squeeze=False)[:, 0]
    for ax, (title, unit, lines) in zip(axes, panels, strict=False):
        for label, y in lines:
            ax.plot(t, y, lw=1.0, label=label)
        ax.set_title(title, loc="left", fontsize=10)
        ax.set_ylabel(unit)
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right", fontsize=8, ncols=min(len(lines), 4))
    if not panels:
        axes[0].text(0.5, 0.5, "no monitor/control fields recorded", ha="center")
    axes[-1].set_xlabel("simulation time [s]")
    state = "INCOMPLETE (recovered)" if run.recovered else f"status: {run.status}"
    fig.suptitle(f"{run.header.run_name}: {run.n_steps} steps, {run.sim_time_s:.3f} s, {state}")
    png_path = Path(png_path)
    png_path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png_path, dpi=110)
    return png_path
