"""What `linearize` returns: `Mode`, `Equilibrium`, `Linearization`, and their JSON form.

The verdict's tolerances and the method names live here because the results report them
(`Linearization.as_dict`); the method itself is described in the package docstring.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from dualarm_sim.linearize.jacobians import FD_EPS
from dualarm_sim.opspace import SIGMA_MIN_SINGULAR

VERDICT_TOL = 1e-9  # |rho - 1| band of "marginal" for well-conditioned eigenvalues
UNCERTAINTY_FACTOR = 2.0  # band = max(VERDICT_TOL, this * the eigenvalue's FD uncertainty)
METHODS = {
    "transitionFD": "mjd_transitionFD with the controller as control callback (continuous)",
    "step-FD": "own central FD of mj_step with the controller as control callback "
    "(continuous; mjd_transitionFD refuses RK4)",
    "sampled-augmented": "central FD of the per-period map of the digital controller (the "
    "scenario's own stepper), its output queue and sensor chain in the state",
}


@dataclass(frozen=True, eq=False)
class Mode:
    """One eigenvalue of A (one per complex-conjugate pair, Im >= 0) and what it moves.

    eigenvalue: discrete-time lambda per period T. magnitude: |lambda|. uncertainty: estimated
    FD error of lambda. s: log(lambda)/T [1/s] (real part -inf for lambda = 0).
    frequency_hz: |Im s|/(2 pi). damping_ratio: -Re s/|s| (nan for s = 0). neutral: |lambda|
    within max(VERDICT_TOL, UNCERTAINTY_FACTOR * uncertainty) of 1. joints: (name, share of
    |dq|^2) of the top joints. tool: (arm/axis, amplitude per unit |dq|) of the top tool axes
    (m/rad, rad/rad). A mode with no joint motion (a delay-queue or sensor-filter mode) has
    CONTROLLER_STATE as its only joint and tool entry.
    """

    eigenvalue: complex
    magnitude: float
    uncertainty: float
    s: complex
    frequency_hz: float
    damping_ratio: float
    neutral: bool
    joints: tuple[tuple[str, float], ...]
    tool: tuple[tuple[str, float], ...]

    def as_dict(self) -> dict[str, Any]:
        return {
            "eigenvalue": [self.eigenvalue.real, self.eigenvalue.imag],
            "magnitude": self.magnitude,
            "uncertainty": self.uncertainty,
            "s": [_finite_or_none(self.s.real), self.s.imag],
            "frequency_hz": self.frequency_hz,
            "damping_ratio": _finite_or_none(self.damping_ratio),
            "neutral": self.neutral,
            "joints": [[name, share] for name, share in self.joints],
            "tool": [[name, amp] for name, amp in self.tool],
        }


@dataclass(frozen=True, eq=False)
class Equilibrium:
    """Closed-loop rest state for the final setpoint.

    qpos (nq,) [rad]; qacc_residual: max|qacc| [rad/s^2] there at qvel = 0; iterations: Newton
    iterations in all; converged: last step < NEWTON_STEP_TOL rad, within NEWTON_MAX_TRAVEL
    of the start (and, after continuation, the setpoint reached); last_step [rad]; saturated:
    joints at their torque limit there (the linearisation is then of the clamped law);
    static_null_directions: near-zero singular values of d qacc / d q (neutral directions);
    sigma_min: smallest singular value of either arm's J; continuation_stages: 0 when Newton
    from the IK guess converged directly.
    """

    qpos: np.ndarray
    qacc_residual: float
    iterations: int
    converged: bool
    last_step: float
    saturated: tuple[str, ...]
    static_null_directions: int
    sigma_min: float = math.nan  # smallest singular value of either arm's J there
    continuation_stages: int = 0  # setpoint-continuation stages needed (0: direct Newton)

    @property
    def found(self) -> bool:
        """Newton converged to a regular (non-singular) configuration."""
        return self.converged and self.sigma_min >= SIGMA_MIN_SINGULAR


@dataclass(frozen=True, eq=False)
class Linearization:
    """The closed-loop linearisation of one scenario (see the package docstring).

    A: (n, n) Jacobian of the map over one period, state labels in ``state_labels``.
    method: a key of METHODS. period_s: T [s] (timestep, or P * timestep when sampled).
    spectral_radius: max |lambda|; growth_rate_per_s: log(rho)/T [1/s]; margin: 1 - rho.
    verdict: "stable" | "marginal" | "unstable". modes: every mode, |lambda| descending.
    qpos: equilibrium; qacc_residual [rad/s^2]. fd_error: ||A(eps) - A(2 eps)||_2 / ||A||_2.
    cross_check: max|A - A_check| / max|A| against the independent FD (None if not run).
    """

    scenario: str
    A: np.ndarray
    method: str
    period_s: float
    timestep_s: float
    period_steps: int
    delay_steps: int
    state_labels: tuple[str, ...]
    eigenvalues: np.ndarray
    spectral_radius: float
    growth_rate_per_s: float
    margin: float
    verdict: str
    modes: tuple[Mode, ...]
    qpos: np.ndarray
    qacc_residual: float
    equilibrium: Equilibrium
    fd_error: float
    cross_check: float | None
    cross_check_method: str | None
    wall_time_s: float
    info: dict[str, Any] = field(default_factory=dict)

    @property
    def most_dangerous(self) -> Mode:
        """The mode of largest |lambda|."""
        return self.modes[0]

    @property
    def slowest(self) -> Mode | None:
        """The stable mode of |lambda| closest to 1 from below (neutral ones excluded)."""
        stable = [m for m in self.modes if not m.neutral and m.magnitude < 1.0]
        return stable[0] if stable else None

    @property
    def neutral_modes(self) -> tuple[Mode, ...]:
        return tuple(m for m in self.modes if m.neutral)

    def as_dict(self) -> dict[str, Any]:
        """Every number, JSON-ready (complex as [re, im], non-finite as None)."""
        slowest = self.slowest
        out = {
            "scenario": self.scenario,
            "verdict": self.verdict,
            "method": self.method,
            "method_description": METHODS[self.method],
            "period_s": self.period_s,
            "timestep_s": self.timestep_s,
            "period_steps": self.period_steps,
            "delay_steps": self.delay_steps,
            "spectral_radius": self.spectral_radius,
            "growth_rate_per_s": self.growth_rate_per_s,
            "margin": self.margin,
            "verdict_tolerance": VERDICT_TOL,
            "fd_eps": FD_EPS,
            "fd_error": self.fd_error,
            "cross_check": self.cross_check,
            "cross_check_method": self.cross_check_method,
            "most_dangerous_mode": self.most_dangerous.as_dict(),
            "slowest_mode": None if slowest is None else slowest.as_dict(),
            "neutral_modes": [m.as_dict() for m in self.neutral_modes],
            "equilibrium": {
                "qpos": self.qpos.tolist(),
                "qacc_residual": self.qacc_residual,
                "newton_iterations": self.equilibrium.iterations,
                "continuation_stages": self.equilibrium.continuation_stages,
                "converged": self.equilibrium.converged,
                "found": self.equilibrium.found,
                "sigma_min": self.equilibrium.sigma_min,
                "last_step_rad": self.equilibrium.last_step,
                "saturated_joints": list(self.equilibrium.saturated),
                "static_null_directions": self.equilibrium.static_null_directions,
            },
            "modes": [m.as_dict() for m in self.modes],
            "eigenvalues": [[complex(v).real, complex(v).imag] for v in self.eigenvalues],
            "state_labels": list(self.state_labels),
            "A": self.A.tolist(),
            "wall_time_s": self.wall_time_s,
            **self.info,
        }
        return _json_safe(out)


def _finite_or_none(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def _json_safe(obj: Any) -> Any:
    """Non-finite floats -> None, recursively (strict JSON has no NaN or Infinity)."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_json_safe(v) for v in obj]
    return obj
