"""Rotations: the orientation potential of THEORY section 3 and small helpers.

Conventions: rotation matrices R_WA map frame-A coordinates to world; quaternions are MuJoCo's
(w, x, y, z) everywhere inside the package (converted to (x, y, z, w) only at the Rerun/MCAP
boundary); angular vectors are in the world frame.
"""

from __future__ import annotations

import numpy as np


def vee(S: np.ndarray) -> np.ndarray:
    """Axial vector of the skew part of a 3x3 matrix: vee(S) = 1/2 [S32-S23, S13-S31, S21-S12]."""
    return 0.5 * np.array([S[2, 1] - S[1, 2], S[0, 2] - S[2, 0], S[1, 0] - S[0, 1]])


def orientation_potential(R: np.ndarray, R_d: np.ndarray, k_rot: float) -> float:
    """U_rot = k_rot/2 tr(I - R_d^T R) [J]; equals k_rot (1 - cos theta) for angle theta."""
    return 0.5 * k_rot * (3.0 - float(np.sum(R_d * R)))


def orientation_torque(R: np.ndarray, R_d: np.ndarray, k_rot: float) -> np.ndarray:
    """Restoring torque [N m], world frame, shape (3,): -k_rot/2 vee(R R_d^T - R_d R^T).

    It is minus the gradient of `orientation_potential` with respect to a world-frame rotation
    of R, so its power is exactly -d/dt U_rot. For small angles, ~ -k_rot * theta * axis.
    """
    return -k_rot * vee(R @ R_d.T)


def rotation_vector(R: np.ndarray) -> np.ndarray:
    """Rotation vector theta*axis [rad] of a rotation matrix (theta in [0, pi))."""
    cos_theta = np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)
    theta = float(np.arccos(cos_theta))
    axis_sin = vee(R)  # = sin(theta) * axis
    if theta < 1e-8:
        return axis_sin
    return axis_sin * (theta / np.sin(theta))
