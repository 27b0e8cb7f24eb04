"""Reference schedules: desired tool poses and the desired force, piecewise constant in time.

The runner advances the schedule at step boundaries (`References.at(t)`), so a setpoint jump
happens between two physics steps, never inside an RK4 step. THEORY section 4: the Lyapunov
certificate applies between jumps; the monitor books each jump as a known change of V.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Setpoint:
    """Desired state over one segment of the schedule.

    p_1d, p_2d: desired tool positions of leader and follower [m], (3,).
    R_1d, R_2d: desired tool rotations, (3, 3).
    F_d: desired follower wrench in the paper's sign (F_c = -F_s) [N, N m], (6,).
    """

    p_1d: np.ndarray
    R_1d: np.ndarray
    p_2d: np.ndarray
    R_2d: np.ndarray
    F_d: np.ndarray


@dataclass(frozen=True)
class References:
    """A schedule: segment start times [s] (first is 0.0) and their setpoints."""

    times: tuple[float, ...]
    setpoints: tuple[Setpoint, ...]

    def index_at(self, t: float) -> int:
        """Index of the segment active at time t [s] (a jump at t_j is active from t_j on)."""
        # Times are on the step grid; a half-step tolerance absorbs rounding of t.
        return int(np.searchsorted(np.asarray(self.times), t + 1e-9, side="right")) - 1

    def at(self, t: float) -> Setpoint:
        return self.setpoints[self.index_at(t)]
