"""Control laws and the sensor model as pure functions of state (THEORY section 3).

All vectors are world-frame. A wrench or twist is (..., 6): force [N] / linear velocity [m/s]
first, then torque [N m] / angular velocity [rad/s]. Gains are per world axis, shape (3,).
Every function broadcasts over leading axes, so the same code evaluates one state inside the
physics step and a block of states in the energy monitor.
"""

from __future__ import annotations

import numpy as np

from dualarm_sim.rotation import orientation_torque, vee


def pd_wrench(
    p: np.ndarray,
    R: np.ndarray,
    xdot: np.ndarray,
    p_d: np.ndarray,
    R_d: np.ndarray,
    kp: np.ndarray,
    kv: np.ndarray,
    kp_rot: float,
    kv_rot: float,
) -> np.ndarray:
    """Operational-space PD wrench, paper (4.12)/(4.13) without the gravity term, (..., 6).

    W = [Kp (p_d - p) - Kv v ;  -kp_rot/2 vee(R R_d^T - R_d R^T) - kv_rot w].
    The rotational part derives from the potential kp_rot/2 tr(I - R_d^T R), so the energy
    accounting of THEORY section 4 stays exact.
    """
    force = kp * (p_d - p) - kv * xdot[..., :3]
    torque = orientation_torque(R, R_d, kp_rot) - kv_rot * xdot[..., 3:]
    return np.concatenate([force, torque], axis=-1)


def spring_wrench(
    p_G: np.ndarray, R_G: np.ndarray, p_2: np.ndarray, R_2: np.ndarray, ks: float, kr: float
) -> np.ndarray:
    """Sensor model: wrench the load exerts on the follower, F_s = Ks d, (..., 6).

    Force ks (p_G - p_2) [N]; torque about the follower's tool point kr sin(theta) axis [N m],
    with R_G R_2^T = rotation by theta about axis. This is what the native MuJoCo force/torque
    sensor reads (tests/test_scene.py checks it to 1e-9 relative); being a function of
    position only, it is available inside the control callback, where MuJoCo's acceleration-stage
    sensors are not yet computed.
    """
    return np.concatenate([ks * (p_G - p_2), kr * vee(R_G @ np.swapaxes(R_2, -1, -2))], axis=-1)


def force_wrench(F_c: np.ndarray, F_d: np.ndarray, kf: np.ndarray) -> np.ndarray:
    """Follower force law, paper (4.47) without the gravity term: W = Kf (F_d - F_c), (..., 6).

    F_c is the paper's measured reaction force, F_c = -F_s (THEORY section 1); kf has shape (6,).
    """
    return kf * (F_d - F_c)
