"""Rotations: the orientation potential of THEORY section 3 and small helpers.

Conventions: rotation matrices R_WA map frame-A coordinates to world; quaternions are MuJoCo's
(w, x, y, z) everywhere inside the package (converted to (x, y, z, w) only at the Rerun/MCAP
boundary); angular vectors are in the world frame. Functions broadcast over leading axes:
R has shape (..., 3, 3).
"""

from __future__ import annotations

import numpy as np

# Flat indices of S32, S13, S21 and of S23, S31, S12 in a row-major 3x3 matrix.
_FLAT_A, _FLAT_B = np.array([7, 2, 3]), np.array([5, 6, 1])


def vee(S: np.ndarray) -> np.ndarray:
    """Axial vector of the skew part of 3x3 matrices: 1/2 [S32-S23, S13-S31, S21-S12], (..., 3)."""
    # One flat index per element is ~3x faster than two; ravel is the cheapest view of one.
    flat = S.ravel() if S.ndim == 2 else S.reshape((*S.shape[:-2], 9))
    return 0.5 * (flat[..., _FLAT_A] - flat[..., _FLAT_B])


def orientation_potential(R: np.ndarray, R_d: np.ndarray, k_rot: float) -> np.ndarray | float:
    """U_rot = k_rot/2 tr(I - R_d^T R) [J], shape (...); equals k_rot (1 - cos theta)."""
    return 0.5 * k_rot * (3.0 - np.sum(R_d * R, axis=(-2, -1)))


def orientation_torque(R: np.ndarray, R_d: np.ndarray, k_rot: float) -> np.ndarray:
    """Restoring torque [N m], world frame, shape (..., 3): -k_rot/2 vee(R R_d^T - R_d R^T).

    It is minus the gradient of `orientation_potential` with respect to a world-frame rotation
    of R, so its power is exactly -d/dt U_rot. For small angles, ~ -k_rot * theta * axis.
    """
    return -k_rot * vee(R @ np.swapaxes(R_d, -1, -2))


def rotation_vector(R: np.ndarray) -> np.ndarray:
    """Rotation vector theta*axis [rad] of rotation matrices (theta in [0, pi)), (..., 3)."""
    cos_theta = np.clip((np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0, -1.0, 1.0)
    theta = np.arccos(cos_theta)
    axis_sin = vee(R)  # = sin(theta) * axis
    sin_theta = np.sin(theta)
    small = theta < 1e-8
    factor = np.where(small, 1.0, theta / np.where(small, 1.0, sin_theta))
    return axis_sin * factor[..., None]
