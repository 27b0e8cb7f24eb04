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
    """The tracking figures of a run, accumulated block by block in bounded memory.

    Kept: running sums and extrema over the states during motion (squared position error,
    peak errors, internal force range), and for the lag search one running sum of squared
    distances per trial delay (MAX_LAG / h + 1 of them) with the path's positions over the
    last MAX_LAG (a ring of MAX_LAG / h + 1 states): memory independent of the run's length.
    The sums are added in another order than `tracking_figures`' whole-array means (the
    definition): the same figures to round-off (tests/test_bounded_monitor.py), and the same
    for any block split.
    """

    def __init__(
        self, path: LoadPath, p_1_home: np.ndarray, R_1_home: np.ndarray, h: float
    ) -> None:
        self.path, self.h = path, float(h)
        self._o = R_1_home.T @ (path.centre - p_1_home)
        self._R_home_T = R_1_home.T
        self._K = round(MAX_LAG / self.h) if self.h > 0 else 0  # the longest trial delay
        self._lag_sums = np.zeros(self._K + 1)  # [m^2] per trial delay k (steps)
        self._ring = np.zeros((0, 3))  # the path's positions at the last <= K states [m]
        self._p_ref0: np.ndarray | None = None  # the path at state 0 (before it: at rest)
        self.n = 0  # states added
        self._moving = 0  # states during motion
        self._err2 = 0.0  # [m^2] sum of squared position errors during motion
        self._err_peak = self._angle_peak = -np.inf
        self._F_min, self._F_max = np.inf, -np.inf

    def add(
        self, t: np.ndarray, p_1: np.ndarray, R_1: np.ndarray, internal_force: np.ndarray
    ) -> None:
        """The next states, in order from state 0: t [s] (m,), the step grid k h; leader
        tool poses p_1 [m] (m, 3), R_1 (m, 3, 3); internal_force [N] (m,)."""
        m = len(t)
        if m == 0:
            return
        p_L = p_1 + np.einsum("nij,j->ni", R_1, self._o)
        R_L = R_1 @ self._R_home_T
        p_ref, R_ref, v_ref, w_ref = self.path.state(np.asarray(t, dtype=float))
        if self._p_ref0 is None:
            self._p_ref0 = p_ref[0].copy()
        moving = (np.linalg.norm(v_ref, axis=1) + np.linalg.norm(w_ref, axis=1)) > 0
        ext = np.concatenate([self._ring, p_ref])  # states n - len(ring) .. n + m - 1
        if moving.any():
            err = np.linalg.norm(p_L - p_ref, axis=1)[moving]
            angle = np.linalg.norm(rotation_vector(R_L @ np.swapaxes(R_ref, -1, -2)), axis=1)[
                moving
            ]
            F = np.asarray(internal_force)[moving]
            self._moving += int(np.count_nonzero(moving))
            self._err2 += float(np.sum(err**2))
            self._err_peak = max(self._err_peak, float(err.max()))
            self._angle_peak = max(self._angle_peak, float(angle.max()))
            self._F_min, self._F_max = (
                min(self._F_min, float(F.min())),
                max(self._F_max, float(F.max())),
            )
            # the path delayed by k steps at state i is the path at state max(i - k, 0)
            index = np.flatnonzero(moving)
            state = self.n + index
            p_now = p_L[index]
            for k in range(self._K + 1):
                src = state - k
                p_late = np.where(
                    (src >= 0)[:, None],
                    ext[np.clip(src - (self.n - len(self._ring)), 0, len(ext) - 1)],
                    self._p_ref0,
                )
                self._lag_sums[k] += float(np.sum((p_now - p_late) ** 2))
        self._ring = ext[-self._K :] if self._K else ext[:0]
        self.n += m

    def figures(self) -> dict[str, float | None]:
        """The summary's ``tracking`` figures (as `tracking_figures`) of the states added."""
        if not self._moving:
            none: dict[str, float | None] = dict.fromkeys(
                ("path_error_rms_m", "path_error_peak_m", "path_angle_error_peak_rad",
                 "internal_force_min_N", "internal_force_max_N", "lag_s"),
            )  # fmt: skip
            return {"path_end_s": self.path.end, **none}
        rms = np.sqrt(self._lag_sums / self._moving)
        lag = int(np.argmin(rms)) * self.h if self.n > 1 else 0.0  # the first of equal ones
        return {
            "path_end_s": self.path.end,
            "path_error_rms_m": float(np.sqrt(self._err2 / self._moving)),
            "path_error_peak_m": self._err_peak,
            "path_angle_error_peak_rad": self._angle_peak,
            "internal_force_min_N": self._F_min,
            "internal_force_max_N": self._F_max,
            "lag_s": lag,
        }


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
    o = R_1_home.T @ (path.centre - p_1_home)
    p_L = p_1 + np.einsum("nij,j->ni", R_1, o)
    R_L = R_1 @ R_1_home.T
    angle_all = np.linalg.norm(rotation_vector(R_L @ np.swapaxes(path.state(t)[1], -1, -2)), axis=1)
    force = internal_force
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
