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
    p_ref, R_ref, v_ref, w_ref = path.state(t)
    moving = (np.linalg.norm(v_ref, axis=1) + np.linalg.norm(w_ref, axis=1)) > 0
    if not moving.any():
        none: dict[str, float | None] = dict.fromkeys(
            ("path_error_rms_m", "path_error_peak_m", "path_angle_error_peak_rad",
             "internal_force_min_N", "internal_force_max_N", "lag_s"),
        )  # fmt: skip
        return {"path_end_s": path.end, **none}
    err = np.linalg.norm(p_L - p_ref, axis=1)[moving]
    angle = np.linalg.norm(rotation_vector(R_L @ np.swapaxes(R_ref, -1, -2)), axis=1)[moving]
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
    F = internal_force[moving]
    return {
        "path_end_s": path.end,
        "path_error_rms_m": float(np.sqrt(np.mean(err**2))),
        "path_error_peak_m": float(err.max()),
        "path_angle_error_peak_rad": float(angle.max()),
        "internal_force_min_N": float(F.min()),
        "internal_force_max_N": float(F.max()),
        "lag_s": lag,
    }
