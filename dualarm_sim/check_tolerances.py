"""The tolerances of ``dualarm check``: how far each golden metric may move, and why.

One table, `TOLERANCES` (a row per summary metric; vector metrics per component), and
`IGNORED` (summary keys deliberately not compared, each with its reason). `check.py` compares
with them; a test keeps every summary key in one of the two.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class Tolerance:
    """How far a metric may move from its golden value.

    kind: "exact" (==, for strings, ints, verdicts); "close" (|now - golden| <= rel * |golden|
    + abs); "log" (for non-negative quantities that live on a log scale: values below
    ``abs`` count as ``abs``, then the ratio now/golden must be within [1/factor, factor]);
    "steps" (a time [s] that may shift by ``steps`` physics steps). None (and NaN) must match
    None (NaN) in every kind.
    """

    kind: str
    rel: float = 0.0
    abs: float = 0.0
    factor: float = 1.0
    steps: int = 0

    def describe(self, timestep: float | None = None) -> str:
        if self.kind == "exact":
            return "exact"
        if self.kind == "close":
            return f"±({self.rel:g} rel + {self.abs:g})"
        if self.kind == "log":
            return f"×÷{self.factor:g} (floor {self.abs:g})"
        dt = f" = {self.steps * timestep:g} s" if timestep else ""
        return f"±{self.steps} steps{dt}"

    def passes(self, golden: Any, now: Any, timestep: float | None) -> bool:
        if golden is None or now is None:
            return golden is None and now is None
        if self.kind == "exact":
            return type(golden) is type(now) and golden == now
        g, n = float(golden), float(now)
        if math.isnan(g) or math.isnan(n):
            return math.isnan(g) and math.isnan(n)
        if g == n:  # also equal infinities
            return True
        if math.isinf(g) or math.isinf(n):
            return False
        if self.kind == "close":
            return abs(n - g) <= self.rel * abs(g) + self.abs
        if self.kind == "log":
            g, n = max(abs(g), self.abs), max(abs(n), self.abs)
            return max(g / n, n / g) <= self.factor
        if self.kind == "steps":
            return abs(n - g) <= (self.steps + 1e-6) * float(timestep or 0.0)
        raise ValueError(f"unknown tolerance kind {self.kind!r}")


# The tolerances, one row per summary metric (vector metrics: per component), and why.
# The runs are deterministic: on one machine every metric repeats bit for bit
# (tests/test_scenarios_all.py), so the tolerances only absorb what differs across platforms,
# BLAS and compilers (round-off, amplified by the run's dynamics) and reject anything a code or
# scenario change would do.
TOLERANCES: dict[str, Tolerance] = {
    # The run's outcome: a changed verdict or status is the regression this check exists for.
    "verdict": Tolerance("exact"),
    "status": Tolerance("exact"),
    # Why a run diverged (None unless it did): part of the outcome.
    "divergence_reason": Tolerance("exact"),
    # Echo of the configuration: differs only if the scenario or CHECK_OVERRIDES changed.
    "strategy": Tolerance("exact"),
    "mode": Tolerance("exact"),
    "integrator": Tolerance("exact"),
    "timestep": Tolerance("close", rel=1e-12),
    # Steps run: the duration, or where the run diverged; exact.
    "steps": Tolerance("exact"),
    # Divergence time: may move by a few steps when round-off crosses the runaway threshold.
    "diverged_at_s": Tolerance("steps", steps=3),
    # Equilibria (THEORY section 5) are smooth functions of gains and geometry; round-off
    # gives ~1e-12 relative, a gain change >= 1e-4. 1e-6 relative, plus an absolute floor at
    # the noise of components that are zero at equilibrium (~1e-9 N, 1e-10 m).
    "final_internal_force_N": Tolerance("close", rel=1e-6, abs=1e-6),  # [N]
    "final_sensor_force_N": Tolerance("close", rel=1e-6, abs=1e-6),  # [N], per world axis
    "final_sensor_torque_Nm": Tolerance("close", rel=1e-6, abs=1e-7),  # [N m], per world axis
    "final_position_error_m": Tolerance("close", rel=1e-6, abs=1e-9),  # [m], per arm
    # Energies [J]: V at the start, end and minimum; same reasoning, floor below the smallest
    # meaningful V (rest states have V ~ 1e-13 J of round-off).
    "V0": Tolerance("close", rel=1e-6, abs=1e-9),
    "V_end": Tolerance("close", rel=1e-6, abs=1e-9),
    "V_min": Tolerance("close", rel=1e-6, abs=1e-9),
    # Largest audited dV/dt [W]: ~0 (round-off, 1e-10 W) for a certified run that comes to
    # rest, large for a violated one; 1e-3 relative + 1 uW, well below the verdict's own
    # tolerance, so a certified run cannot drift toward a violation unnoticed.
    "max_dVdt": Tolerance("close", rel=1e-3, abs=1e-6),
    # Fraction of audited steps beyond the tolerance: 0 when certified; one step per 1000.
    "frac_steps_dVdt_positive": Tolerance("close", abs=1e-3),
    # First violation time (None if certified): a few steps, like every threshold crossing.
    "first_violation_s": Tolerance("steps", steps=3),
    # Largest excess over the tolerance [W]: 0 when certified; order of magnitude otherwise.
    "max_violation_W": Tolerance("log", factor=2.0, abs=1e-6),
    # Audit residuals (relative): integration-error sized (1e-7 for RK4 at 1 ms, 1e-2 for a
    # first-order step), they move with any change of the dynamics or the monitor; compared on
    # a log scale, within a factor 2 (round-off moves them by far less), floor 1e-9.
    "audit_residual_rel_rms": Tolerance("log", factor=2.0, abs=1e-9),
    "audit_residual_rel_max": Tolerance("log", factor=2.0, abs=1e-9),
    # The verdict's audit tolerance: a constant of verdict.py per integrator; any change shows.
    "audit_tolerance": Tolerance("close", rel=1e-12),
    # Monitor vs MuJoCo energies: round-off sized (1e-11) when the model and V agree; a log
    # compare with a 1e-9 floor only catches a real disagreement.
    "mujoco_energy_mismatch": Tolerance("log", factor=2.0, abs=1e-9),
    # Convergence time (None = never settled): a threshold crossing, a few steps.
    "converged_at_s": Tolerance("steps", steps=3),
    # Hessian of V's potential at the equilibrium (finite differences, ~1e-8 relative
    # truncation and round-off): 1e-5 relative + 1e-6 N m/rad; its sign is in the verdict.
    "V_hessian_min_eig": Tolerance("close", rel=1e-5, abs=1e-6),
    "V_hessian_max_eig": Tolerance("close", rel=1e-5, abs=1e-6),
    # Whether the equilibrium search converged: exact (it decides between verdicts).
    "V_equilibrium_found": Tolerance("exact"),
    # Steps with a clamped joint torque: exact (a change means the loop hit its limits).
    "saturated_steps": Tolerance("exact"),
    # Setpoint jumps: their number exactly, their times exactly (they are scheduled), their
    # energy jumps [J] like V.
    "setpoint_jumps.count": Tolerance("exact"),
    "setpoint_jumps.t_s": Tolerance("close", rel=1e-12),
    "setpoint_jumps.dV_J": Tolerance("close", rel=1e-6, abs=1e-9),
    # What the loop did (stable / unstable / diverged / unknown): part of the outcome, exact.
    "stability": Tolerance("exact"),
    # Share of states the audit covered: a count ratio; a change of one state in 1e4 shows.
    "audited_fraction": Tolerance("close", abs=1e-4),
    # Largest rise of V net of booked energy [J] and relative to max|V|: round-off (~1e-13 J,
    # 1e-11) for a certified run, order one for an unstable one; a log compare, floor 1e-9 J
    # (1e-9 relative), far below GROWTH_REL_TOL, so a drift toward it shows.
    "V_growth_J": Tolerance("log", factor=2.0, abs=1e-9),
    "V_growth_rel": Tolerance("log", factor=2.0, abs=1e-9),
    # Fraction of the last quarter's states with a clamped joint: a count ratio, 1e-3.
    "late_saturated_fraction": Tolerance("close", abs=1e-3),
    # Discrete-time (per control period) audit, None in continuous mode: periods audited and
    # increasing exactly (counts), the first increase a threshold crossing (a few steps), the
    # largest excess [J] and the closure residual (first-order right-endpoint sums) on a log
    # scale like the stencil audit's residual.
    "discrete_periods": Tolerance("exact"),
    "discrete_periods_increasing": Tolerance("exact"),
    "discrete_first_increase_s": Tolerance("steps", steps=3),
    "discrete_max_excess_J": Tolerance("log", factor=2.0, abs=1e-12),
    "discrete_residual_rel": Tolerance("log", factor=2.0, abs=1e-9),
    # Preconditions of the certificate, met or not (per name), and the unmet ones' one-line
    # details: booleans and text fixed by the scenario and the run's outcome, exact.
    "preconditions": Tolerance("exact"),
    "preconditions_unmet": Tolerance("exact"),
    # Tracking of a load path (present when targets.path is set): the path's end is scheduled;
    # errors [m, rad] and the internal force's range [N] are smooth functions of the run, like
    # the equilibria above; the lag is a grid search on the step grid, a few steps.
    "tracking.path_end_s": Tolerance("close", rel=1e-12),
    "tracking.path_error_rms_m": Tolerance("close", rel=1e-6, abs=1e-9),
    "tracking.path_error_peak_m": Tolerance("close", rel=1e-6, abs=1e-9),
    "tracking.path_angle_error_peak_rad": Tolerance("close", rel=1e-6, abs=1e-9),
    "tracking.internal_force_min_N": Tolerance("close", rel=1e-6, abs=1e-6),
    "tracking.internal_force_max_N": Tolerance("close", rel=1e-6, abs=1e-6),
    "tracking.lag_s": Tolerance("steps", steps=3),
}

# Summary keys that are deliberately not compared, and why.
IGNORED: dict[str, str] = {
    "scenario": "the golden file's name",
    "sim_time_s": "steps * timestep, both compared",
    "wall_time_s": "wall clock: machine-dependent, never compared",
    "backend": "recorded in the golden header (which implementation ran the law); a difference "
    "is a warning: the backends agree to 1e-9 (tests/test_native.py)",
    "backend_reason": "why that backend ran (text)",
    "monitor_fields": "layout of the recording, not a result",
    "stability_evidence": "prose naming the evidence; its numbers are compared as metrics "
    "(V_growth_rel, late_saturated_fraction, converged_at_s)",
    "dualarm_sim_version": "recorded in the golden header; a difference is a warning",
    "mujoco_version": "recorded in the golden header; a difference is a warning",
    "numpy_version": "recorded in the golden header; a difference is a warning",
}
