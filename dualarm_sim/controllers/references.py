"""Reference schedules: desired tool poses and the desired force, piecewise constant in time.

The runner advances the schedule at step boundaries (`References.at(t)`), so a setpoint jump
happens between two physics steps, never inside an RK4 step. THEORY section 4: the Lyapunov
certificate applies between jumps; the monitor books each jump as a known change of V.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Setpoint:
    """Desired state over one segment of the schedule.

    p_1d, p_2d: desired tool positions of leader and follower [m], (3,).
    R_1d, R_2d: desired tool rotations, (3, 3).
    F_d: desired follower wrench in the paper's sign (F_c = -F_s) [N, N m], (6,).
    p_d, R_d (derived): the two arms' targets stacked, (2, 3) and (2, 3, 3).
    Arrays may carry a leading batch axis (`References.gather`).
    """

    p_1d: np.ndarray
    R_1d: np.ndarray
    p_2d: np.ndarray
    R_2d: np.ndarray
    F_d: np.ndarray
    p_d: np.ndarray = field(init=False, repr=False, compare=False)  # derived, below
    R_d: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        # Both arms' targets stacked on an arm axis, (..., 2, 3) and (..., 2, 3, 3), so a law
        # can treat the two arms as one batch.
        object.__setattr__(self, "p_d", np.stack([self.p_1d, self.p_2d], axis=-2))
        object.__setattr__(self, "R_d", np.stack([self.R_1d, self.R_2d], axis=-3))


@dataclass(frozen=True)
class References:
    """A schedule: segment start times [s] (first is 0.0) and their setpoints."""

    times: tuple[float, ...]
    setpoints: tuple[Setpoint, ...]
    _times: np.ndarray = field(init=False, repr=False, compare=False)  # times as an array

    def __post_init__(self) -> None:
        object.__setattr__(self, "_times", np.asarray(self.times, dtype=float))

    def index_at(self, t: float) -> int:
        """Index of the segment active at time t [s] (a jump at t_j is active from t_j on)."""
        if len(self.times) == 1:
            return 0
        # Times are on the step grid; a 1 ns tolerance absorbs rounding of t.
        return int(np.searchsorted(self._times, t + 1e-9, side="right")) - 1

    def at(self, t: float) -> Setpoint:
        return self.setpoints[self.index_at(t)]

    def gather(self, segments: np.ndarray) -> Setpoint:
        """Setpoints of the given segment indices stacked along a leading axis, (n, ...)."""
        return Setpoint(
            *(
                np.stack([getattr(sp, name) for sp in self.setpoints])[segments]
                for name in ("p_1d", "R_1d", "p_2d", "R_2d", "F_d")
            )
        )
