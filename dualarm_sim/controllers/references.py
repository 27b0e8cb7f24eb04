"""Reference schedules: desired tool poses and the desired force, piecewise constant in time,
optionally carried along a smooth path of the load frame.

The runner advances the schedule at step boundaries (`References.at(t)`), so a setpoint jump
happens between two physics steps, never inside an RK4 step. THEORY section 4: the Lyapunov
certificate applies between jumps; the monitor books each jump as a known change of V.

A `LoadPath` (THEORY section 7) moves the active setpoint smoothly: the load frame (origin
``centre`` at t = 0, world-aligned) follows minimum-jerk quintics between waypoints, in
position and in the angle about one fixed world axis, and both arms' targets (and the desired
wrench) follow it rigidly. The path is a function of continuous time, so the law evaluated
inside the physics step sees it at each integrator stage's time (``data.time``: t, t + h/2,
t + h/2, t + h under RK4), and the monitor at each audited state's time (`References.moving`).
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field
from typing import overload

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


def _skew(w: np.ndarray) -> np.ndarray:
    """[w]x for vectors (..., 3): (..., 3, 3)."""
    z = np.zeros_like(w[..., 0])
    x, y, zz = w[..., 0], w[..., 1], w[..., 2]
    rows = [np.stack([z, -zz, y], -1), np.stack([zz, z, -x], -1), np.stack([-y, x, z], -1)]
    return np.stack(rows, axis=-2)


@dataclass(frozen=True)
class LoadPath:
    """A minimum-jerk path of the load frame through waypoints (THEORY section 7).

    times [s] (m,): waypoint times, strictly increasing, the first 0.0 (the home pose).
    offsets [m] (m, 3): load-frame position offsets from ``centre`` (world frame), first 0.
    angles [rad] (m,): load-frame rotation about ``axis``, first 0.
    axis (3,): unit world axis of the rotation. centre [m] (3,): load-frame origin at t = 0.
    Between waypoints j and j+1 each coordinate follows x_j + (x_j+1 - x_j) s(tau),
    s = 10 tau^3 - 15 tau^4 + 6 tau^5, tau = (t - t_j)/(t_j+1 - t_j): velocity and acceleration
    are zero at every waypoint and continuous everywhere. After the last waypoint it rests.
    """

    times: np.ndarray
    offsets: np.ndarray
    angles: np.ndarray
    axis: np.ndarray
    centre: np.ndarray

    def __post_init__(self) -> None:
        K = _skew(np.asarray(self.axis, dtype=float))
        object.__setattr__(self, "_K", K)
        object.__setattr__(self, "_K2", K @ K)
        object.__setattr__(self, "_time_list", [float(x) for x in self.times])

    @property
    def end(self) -> float:
        """Time [s] of the last waypoint: the targets are at rest from then on."""
        return float(self.times[-1])

    def _state_scalar(self, t: float) -> tuple[np.ndarray, ...]:
        """`state` for one time: the same formulas without array overhead (it runs at every
        integrator stage inside the physics step)."""
        times = self._time_list  # type: ignore[attr-defined]
        j = min(max(bisect.bisect_right(times, t) - 1, 0), len(times) - 2)
        T = times[j + 1] - times[j]
        tau = min(max((t - times[j]) / T, 0.0), 1.0)
        s = tau**3 * (10.0 - 15.0 * tau + 6.0 * tau**2)
        sdot = 30.0 * tau**2 * (1.0 - tau) ** 2 / T
        d_off = self.offsets[j + 1] - self.offsets[j]
        d_ang = float(self.angles[j + 1] - self.angles[j])
        theta = float(self.angles[j]) + d_ang * s
        R_L = np.eye(3) + math.sin(theta) * self._K + (1.0 - math.cos(theta)) * self._K2  # type: ignore[attr-defined]
        p_L = self.centre + self.offsets[j] + d_off * s
        return p_L, R_L, d_off * sdot, self.axis * (d_ang * sdot)

    def state(self, t: np.ndarray | float) -> tuple[np.ndarray, ...]:
        """Load frame at time(s) t [s], shape (...): position p_L [m] (..., 3), rotation R_L
        (..., 3, 3), linear velocity v_L [m/s] (..., 3), angular velocity w_L [rad/s] (..., 3)."""
        if np.ndim(t) == 0:
            return self._state_scalar(float(t))
        t = np.asarray(t, dtype=float)
        j = np.clip(np.searchsorted(self.times, t, side="right") - 1, 0, len(self.times) - 2)
        T = self.times[j + 1] - self.times[j]
        tau = np.clip((t - self.times[j]) / T, 0.0, 1.0)
        s = tau**3 * (10.0 - 15.0 * tau + 6.0 * tau**2)
        sdot = 30.0 * tau**2 * (1.0 - tau) ** 2 / T  # ds/dt [1/s], zero at both ends
        d_off = self.offsets[j + 1] - self.offsets[j]
        d_ang = self.angles[j + 1] - self.angles[j]
        p_L = self.centre + self.offsets[j] + d_off * s[..., None]
        v_L = d_off * sdot[..., None]
        theta = self.angles[j] + d_ang * s
        w_L = self.axis * (d_ang * sdot)[..., None]
        K = _skew(np.broadcast_to(self.axis, (*np.shape(t), 3)))
        sin, cos = np.sin(theta)[..., None, None], np.cos(theta)[..., None, None]
        R_L = np.eye(3) + sin * K + (1.0 - cos) * (K @ K)  # Rodrigues
        return p_L, R_L, v_L, w_L


@dataclass(frozen=True)
class References:
    """A schedule: segment start times [s] (first is 0.0) and their setpoints, and an optional
    path of the load frame that carries the active setpoint (`moving`)."""

    times: tuple[float, ...]
    setpoints: tuple[Setpoint, ...]
    path: LoadPath | None = field(default=None)
    _times: np.ndarray = field(init=False, repr=False, compare=False)  # times as an array

    def __post_init__(self) -> None:
        object.__setattr__(self, "_times", np.asarray(self.times, dtype=float))

    def moving(self, sp: Setpoint, t: np.ndarray | float) -> Setpoint:
        """Setpoint ``sp`` carried by the path to time(s) t [s]: with the load frame at
        (p_L, R_L), p_id = p_L + R_L (p_id,seg - centre), R_id = R_L R_id,seg and the desired
        wrench rotated by R_L. Without a path, ``sp`` itself. ``sp`` may be batched (n, ...)
        with t of shape (n,)."""
        if self.path is None:
            return sp
        p_L, R_L, _, _ = self.path.state(t)
        c = self.path.centre
        if np.ndim(sp.p_1d) == 1:  # one state (the in-step law): plain matrix products
            F = sp.F_d
            return Setpoint(
                p_1d=p_L + R_L @ (sp.p_1d - c), R_1d=R_L @ sp.R_1d,
                p_2d=p_L + R_L @ (sp.p_2d - c), R_2d=R_L @ sp.R_2d,
                F_d=np.concatenate([R_L @ F[:3], R_L @ F[3:]]),
            )  # fmt: skip

        def place(p: np.ndarray) -> np.ndarray:
            return p_L + np.einsum("...ij,...j->...i", R_L, p - c)

        F = sp.F_d
        F_d = np.concatenate(
            [np.einsum("...ij,...j->...i", R_L, F[..., :3]),
             np.einsum("...ij,...j->...i", R_L, F[..., 3:])], axis=-1,
        )  # fmt: skip
        return Setpoint(
            p_1d=place(sp.p_1d), R_1d=R_L @ sp.R_1d, p_2d=place(sp.p_2d), R_2d=R_L @ sp.R_2d,
            F_d=F_d,
        )  # fmt: skip

    def rates(self, moved: Setpoint, t: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """Rates of a moved setpoint at t [s]: the targets' twists (..., 2, 6) [m/s, rad/s],
        pdot_id = v_L + w_L x (p_id - p_L), w_id = w_L (THEORY section 7), and dF_d/dt
        (..., 6) = w_L x F_d per part. Zero without a path or after it ends."""
        shape = np.shape(moved.p_1d)[:-1]
        if self.path is None:
            return np.zeros((*shape, 2, 6)), np.zeros((*shape, 6))
        p_L, _, v_L, w_L = self.path.state(t)
        lever = moved.p_d - p_L[..., None, :]
        v = v_L[..., None, :] + np.cross(w_L[..., None, :], lever)
        twists = np.concatenate([v, np.broadcast_to(w_L[..., None, :], v.shape)], axis=-1)
        F = moved.F_d
        F_dot = np.concatenate([np.cross(w_L, F[..., :3]), np.cross(w_L, F[..., 3:])], axis=-1)
        return twists, F_dot

    def setpoint_at(self, t: float, segment: int | None = None) -> Setpoint:
        """The setpoint in force at time t [s] (of ``segment``, default the active one),
        carried by the path."""
        seg = self.index_at(t) if segment is None else segment
        return self.moving(self.setpoints[seg], t)

    @property
    def final(self) -> Setpoint:
        """The last segment's setpoint where the path ends: the final rest target."""
        end = self.path.end if self.path is not None else 0.0
        return self.moving(self.setpoints[-1], max(end, float(self._times[-1])))

    def gather_at(self, segments: np.ndarray, t: np.ndarray) -> Setpoint:
        """`gather` carried by the path to the times t [s] (n,)."""
        return self.moving(self.gather(segments), t)

    @overload
    def index_at(self, t: float) -> int: ...
    @overload
    def index_at(self, t: np.ndarray) -> np.ndarray: ...
    def index_at(self, t: float | np.ndarray) -> int | np.ndarray:
        """Index of the segment active at time t [s] (a jump at t_j is active from t_j on);
        for an array of times, an int array of the same shape."""
        if isinstance(t, np.ndarray):
            if len(self.times) == 1:
                return np.zeros(t.shape, dtype=int)
            return np.searchsorted(self._times, t + 1e-9, side="right") - 1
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
