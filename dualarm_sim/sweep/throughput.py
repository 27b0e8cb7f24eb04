"""A sweep's throughput against what MuJoCo alone would do on the same cores.

``dualarm sweep`` ends with one line: points/s, physics steps/s (every step every new point
ran, over the whole command's wall time: start-up, per-point build, verdict and linearisation
included) and their ratio to ``cores x raw mj_step``. The raw rate is measured at sweep start
on the base scenario's model: plain `mj_step` from its initial state (the home keyframe, no
control callback, ctrl 0) for about `RAW_SECONDS`, in this process, before the workers start.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import mujoco

from dualarm_sim.build import setup_run
from dualarm_sim.controllers.execution import control_callback
from dualarm_sim.scenario import Scenario, ScenarioError

RAW_SECONDS = 0.2  # [s] long enough for a stable median of 20 batches, short next to a sweep


def raw_step_rate(*scenarios: Scenario, seconds: float = RAW_SECONDS) -> float:
    """Raw `mj_step` rate [steps/s] on one core (median of batches) of the first of the
    scenarios whose model builds; NaN if none does (the sweep then reports no ratio)."""
    for scenario in scenarios:
        try:
            setup = setup_run(scenario)
        except ScenarioError:
            continue  # e.g. a target out of reach: that point becomes an error row
        break
    else:
        return float("nan")
    model, data = setup.scene.model, setup.data
    rates: list[float] = []
    batch = 50
    end = time.perf_counter() + seconds
    with control_callback(None):
        while time.perf_counter() < end or len(rates) < 5:
            t0 = time.perf_counter()
            for _ in range(batch):
                mujoco.mj_step(model, data)
            rates.append(batch / (time.perf_counter() - t0))
    rates.sort()
    return rates[len(rates) // 2]


@dataclass(frozen=True)
class Throughput:
    """What a sweep did per second. points, steps: run now; wall_s [s]: the whole command;
    cores: processes the points ran on; raw_rate [steps/s]: one core's raw mj_step."""

    points: int
    steps: int
    wall_s: float
    cores: int
    raw_rate: float

    @property
    def points_per_s(self) -> float:
        return self.points / self.wall_s if self.wall_s > 0 else float("nan")

    @property
    def steps_per_s(self) -> float:
        return self.steps / self.wall_s if self.wall_s > 0 else float("nan")

    @property
    def ratio(self) -> float:
        """Physics steps/s over cores x raw mj_step steps/s (1 = MuJoCo's own speed)."""
        return self.steps_per_s / (self.cores * self.raw_rate)

    def line(self) -> str:
        if not self.raw_rate > 0:  # NaN: no point's model could be built
            return (
                f"throughput: {self.points_per_s:.2f} points/s, {self.steps_per_s:,.0f} physics "
                "steps/s (raw mj_step not measured: no model of the sweep builds)"
            )
        return (
            f"throughput: {self.points_per_s:.2f} points/s, {self.steps_per_s:,.0f} physics "
            f"steps/s = {self.ratio:.3f} x ({self.cores} cores x raw mj_step "
            f"{self.raw_rate:,.0f} steps/s)"
        )
