"""Tracking figures of a run whose targets move along a load path (THEORY section 7).

The load frame is rigid on the leader's flange (THEORY section 1), so its actual pose follows
from the leader's tool pose through the home offset: with the load frame at (c, I) and the
leader's tool at (p_1h, R_1h) at home, o = R_1h^T (c - p_1h) and the actual load frame is
p_L = p_1 + R_1 o, R_L = R_1 R_1h^T. Its reference is the path itself (targets.path, without
targets.steps or targets.squeeze): a squeeze shows as a constant offset along the load axis.

"During motion" means the states at which the path's twist is non-zero.
"""

from __future__ import annotations

import numpy as np

from dualarm_sim.controllers.references import LoadPath
from dualarm_sim.rotation import rotation_vector

MAX_LAG = 0.5  # [s] longest delay the lag search tries


class TrackingRecord:
    """What the tracking figures need of a run, collected block by block.

    Not streamed: the lag search compares the load frame at every state during motion with
    the path up to MAX_LAG earlier, so the record keeps, per state, the actual load-frame
    position p_L (3) [m], its angle error to the path (1) [rad] and the internal force (1)
    [N]: 40 bytes per state, only for runs with a path (the monitor's window itself is
    bounded). The figures do not depend on how the run was cut into blocks (each state's
    entries are computed from that state alone).
    """

    def __init__(self, path: LoadPath, p_1_home: np.ndarray, R_1_home: np.ndarray) -> None:
        self.path = path
        self._o = R_1_home.T @ (path.centre - p_1_home)
        self._R_home_T = R_1_home.T
        self._t: list[np.ndarray] = []
        self._p_L: list[np.ndarray] = []
        self._angle: list[np.ndarray] = []
        self._force: list[np.ndarray] = []

    def add(
        self, t: np.ndarray, p_1: np.ndarray, R_1: np.ndarray, internal_force: np.ndarray
    ) -> None:
        """The next states: t [s] (m,), leader tool poses p_1 [m] (m, 3), R_1 (m, 3, 3),
        internal_force [N] (m,)."""
        p_L = p_1 + np.einsum("nij,j->ni", R_1, self._o)
        R_L = R_1 @ self._R_home_T
        _, R_ref, _, _ = self.path.state(t)
        angle = np.linalg.norm(rotation_vector(R_L @ np.swapaxes(R_ref, -1, -2)), axis=1)
        self._t.append(np.array(t, dtype=float))
        self._p_L.append(p_L)
        self._angle.append(angle)
        self._force.append(np.array(internal_force, dtype=float))

    def figures(self) -> dict[str, float | None]:
        """The summary's ``tracking`` figures (`tracking_figures`) of the states added."""
        cat = np.concatenate
        if not self._t:
            return _figures(self.path, np.zeros(0), np.zeros((0, 3)), np.zeros(0), np.zeros(0))
        return _figures(self.path, cat(self._t), cat(self._p_L), cat(self._angle), cat(self._force))


def tracking_figures(
    path: LoadPath,
    t: np.ndarray,
    p_1: np.ndarray,
    R_1: np.ndarray,
    p_1_home: np.ndarray,
    R_1_home: np.ndarray,
    internal_force: np.ndarray,
) -> dict[str, float | None]:
    """The summary's ``tracking`` figures.

    t [s] (n,): the step grid from 0, t_k = k h; p_1 [m] (n, 3), R_1 (n, 3, 3): leader tool
    poses; home frame p_1_home (3,), R_1_home (3, 3); internal_force [N] (n,) (F_s along the
    load axis).
    Returns path_end_s; path_error_rms_m and path_error_peak_m (load-frame position error
    during motion); path_angle_error_peak_rad; internal_force_min_N / _max_N during motion;
    lag_s: the delay tau in [0, MAX_LAG] on the step grid that minimises the rms of
    |p_L(t) - p_L,ref(t - tau)| during motion (how far the pair trails the path).
    """
    record = TrackingRecord(path, p_1_home, R_1_home)
    record.add(t, p_1, R_1, internal_force)
    return record.figures()


def _figures(
    path: LoadPath, t: np.ndarray, p_L: np.ndarray, angle_all: np.ndarray, force: np.ndarray
) -> dict[str, float | None]:
    """The figures from per-state load-frame positions p_L (n, 3) [m], angle errors (n,)
    [rad] and internal forces (n,) [N] on the step grid t (n,) [s]."""
    p_ref, _, v_ref, w_ref = path.state(t)
    moving = (np.linalg.norm(v_ref, axis=1) + np.linalg.norm(w_ref, axis=1)) > 0
    if not moving.any():
        none: dict[str, float | None] = dict.fromkeys(
            ("path_error_rms_m", "path_error_peak_m", "path_angle_error_peak_rad",
             "internal_force_min_N", "internal_force_max_N", "lag_s"),
        )  # fmt: skip
        return {"path_end_s": path.end, **none}
    err = np.linalg.norm(p_L - p_ref, axis=1)[moving]
    angle = angle_all[moving]
    h = float(t[1] - t[0]) if len(t) > 1 else 0.0
    best, lag = np.inf, 0.0
    shifts = range(0, round(MAX_LAG / h) + 1) if h > 0 else range(1)
    # t is the step grid from 0, where the path starts at rest: the path delayed by k steps
    # at state i is the path at state max(i - k, 0).
    index = np.flatnonzero(moving)
    for k in shifts:
        p_late = p_ref[np.maximum(index - k, 0)]
        rms = float(np.sqrt(np.mean(np.sum((p_L[index] - p_late) ** 2, axis=1))))
        if rms < best:
            best, lag = rms, k * h
    F = force[moving]
    return {
        "path_end_s": path.end,
        "path_error_rms_m": float(np.sqrt(np.mean(err**2))),
        "path_error_peak_m": float(err.max()),
        "path_angle_error_peak_rad": float(angle.max()),
        "internal_force_min_N": float(F.min()),
        "internal_force_max_N": float(F.max()),
        "lag_s": lag,
    }
