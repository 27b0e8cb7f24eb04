"""The simulated outcome of a scenario (`simulate`) and its agreement with the linearised
verdict (`agrees`, `agrees_outcome`; package docstring, "Agreement")."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from dualarm_sim.linearize.results import Linearization
from dualarm_sim.scenario import Scenario

LATE_FRACTION = 0.25  # "late" = the last quarter of a run
GROWING_RATIO = 1.2  # max|qvel| ratio (second / first half after the last step): growing


@dataclass(frozen=True, eq=False)
class Simulated:
    """What a run of the scenario did, for comparison with the linearised verdict.

    status / verdict: the runner's (summary.json). outcome, the first that applies:
    "diverged" (status); "settled" (converged_at_s is set); "saturated-oscillation" (joints
    still hit their torque limits in the last LATE_FRACTION of the run: a bounded limit cycle,
    typically of a linearly unstable loop held by the limits); "growing" (after the last
    setpoint step, max|qvel| over the second half of the rest of the run exceeds GROWING_RATIO
    times that over the first half: an instability too slow to run away in the time
    simulated); "settling" (still moving, not growing). late_saturated: fraction of the late
    steps with a clamped joint. speed_ratio: that max|qvel| ratio.
    """

    status: str
    verdict: str
    outcome: str
    late_saturated: float
    speed_ratio: float
    summary: dict[str, Any]


def simulate(scenario: Scenario, duration: float | None = None) -> Simulated:
    """Run the scenario (optionally shortened to ``duration`` s) in memory, with no sinks,
    and classify what it did (`Simulated`)."""
    from dualarm_sim.api import run
    from dualarm_sim.scenario import scenario_from_dict, scenario_to_dict

    if duration is not None:
        raw = scenario_to_dict(scenario)
        raw["run"]["duration"] = float(duration)
        scenario = scenario_from_dict(scenario.name, raw)
    result = run(scenario, keep_series=True)  # in memory: nothing written; reads qvel
    summary = result.summary
    n = result.monitor.n_observed
    late = np.asarray(result.monitor.saturated[max(1, int(n * (1 - LATE_FRACTION))) : n])
    late_saturated = float(np.mean(late)) if late.size else 0.0
    # Growth: max|qvel| over the second half of the run after its last setpoint step, over
    # the first half (a step excites motion that then decays in a stable loop).
    times = [st.t for st in scenario.targets.steps] + [
        st.t for st in scenario.controller.force_steps
    ]
    k0 = min(n - 1, round(max(times, default=0.0) / scenario.model.timestep) + 1)
    k1 = (k0 + n) // 2
    qvel = np.abs(np.asarray(result.monitor.qvel[:n]))
    before = float(np.max(qvel[k0:k1])) if k1 > k0 else 0.0
    after = float(np.max(qvel[k1:n])) if n > k1 else 0.0
    ratio = after / before if before > 0 else (math.inf if after > 0 else 1.0)
    if summary["status"] == "diverged":
        outcome = "diverged"
    elif summary.get("converged_at_s") is not None:
        outcome = "settled"
    elif late_saturated > 0:
        outcome = "saturated-oscillation"
    elif ratio > GROWING_RATIO:
        outcome = "growing"
    else:
        outcome = "settling"
    return Simulated(summary["status"], summary["verdict"], outcome, late_saturated, ratio, summary)


def agrees(lin: Linearization, sim: Simulated) -> bool:
    """The agreement rule: linearised "unstable" <=> the run diverged (status "diverged");
    "stable" and "marginal" <=> it completed."""
    return (sim.status == "diverged") == (lin.verdict == "unstable")


def agrees_outcome(lin: Linearization, sim: Simulated) -> bool:
    """The finer rule: "unstable" <=> the run diverged, ended in a saturated oscillation (the
    limit cycle a linearly unstable loop falls into when torque limits bound it) or was still
    growing at its end."""
    lost = sim.outcome in ("diverged", "saturated-oscillation", "growing")
    return lost == (lin.verdict == "unstable")
