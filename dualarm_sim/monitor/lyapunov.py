"""The Lyapunov functions of THEORY section 4, as pure functions of the measured state.

PP (paper (4.44), with the (4.42) typo fixed):
    V = 1/2 xd1^T Lambda_1 xd1 + 1/2 e1^T Kp e1 + 1/2 xd2^T Lambda_2 xd2 + 1/2 e2^T Kp e2
      + 1/2 d^T Ks d
PF (paper (4.55) with the physical spring force instead of (4.50)-(4.51)):
    V = 1/2 xd1^T Lambda_1 xd1 + 1/2 e1^T Kp e1 + 1/(1+kf) 1/2 xd2^T Lambda_2 xd2
      + 1/2 (w - s*)^T Ks (w - s*) - F*^T (p_G - p_G,home)
    F* = kf/(1+kf) F_d,  s* = Ks^-1 F*,  w = -d  (F_c = Ks w)

In 6-D every 1/2 e^T Kp e includes the orientation potential kp_rot/2 tr(I - R_d^T R) and
1/2 d^T Ks d the sensor's kr (1 - cos theta). Kinetic terms are computed in joint space
(1/2 xd^T Lambda xd = 1/2 qd^T M qd, THEORY section 2). The constant F*^T p_G,home only
fixes V's offset. The same formula is used whatever gains a scenario gives.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dualarm_sim.controllers.base import Gains
from dualarm_sim.controllers.references import Setpoint
from dualarm_sim.rotation import orientation_potential, orientation_torque


@dataclass(frozen=True)
class LyapunovForm:
    """Which V and its constants. strategy: "pp" or "pf". kf_scalar: the isotropic kf [-]
    PF's V uses (the mean of the six wrench gains). ks [N/m], kr [N m/rad]. p_G_home [m] (3,)."""

    strategy: str
    gains: Gains
    ks: float
    kr: float
    p_G_home: np.ndarray

    @property
    def kf_scalar(self) -> float:
        return float(np.mean(self.gains.kf))

    @property
    def kinetic_weights(self) -> tuple[float, float]:
        """Weights of the leader's / follower's kinetic energy in V."""
        if self.strategy == "pf":
            return (1.0, 1.0 / (1.0 + self.kf_scalar))
        return (1.0, 1.0)

    def force_star(self, F_d: np.ndarray) -> np.ndarray:
        """F* = kf/(1+kf) F_d [N, N m] (6,): sensed reaction force at the PF equilibrium."""
        kf = self.gains.kf
        return kf / (1.0 + kf) * F_d


@dataclass(frozen=True)
class Geometry:
    """Tool frames (index 0 leader) and the grasp frame; arrays may carry a leading batch axis.

    p: positions [m] (..., 2, 3); R: rotations (..., 2, 3, 3); p_G (..., 3); R_G (..., 3, 3).
    """

    p: np.ndarray
    R: np.ndarray
    p_G: np.ndarray
    R_G: np.ndarray


def pd_potential(
    p: np.ndarray, R: np.ndarray, p_d: np.ndarray, R_d: np.ndarray, g: Gains
) -> np.ndarray:
    """1/2 e^T Kp e incl. the orientation potential [J], (...); e = x - x_d."""
    e = p - p_d
    return 0.5 * np.sum(e * g.kp * e, axis=-1) + orientation_potential(R, R_d, g.kp_rot)


def potential(form: LyapunovForm, geo: Geometry, sp: Setpoint) -> np.ndarray:
    """The potential part of V [J], shape (...), for this geometry and setpoint."""
    g = form.gains
    p_1, p_2 = geo.p[..., 0, :], geo.p[..., 1, :]
    R_1, R_2 = geo.R[..., 0, :, :], geo.R[..., 1, :, :]
    U = pd_potential(p_1, R_1, sp.p_1d, sp.R_1d, g)
    d = geo.p_G - p_2
    U_rot_spring = orientation_potential(geo.R_G, R_2, form.kr)
    if form.strategy == "pf":
        F_star = form.force_star(sp.F_d)[..., :3]
        w_minus_s = -d - F_star / form.ks  # w - s*, with w = -d
        U = U + 0.5 * form.ks * np.sum(w_minus_s * w_minus_s, axis=-1) + U_rot_spring
        return U - np.sum(F_star * (geo.p_G - form.p_G_home), axis=-1)
    U = U + pd_potential(p_2, R_2, sp.p_2d, sp.R_2d, g)
    return U + 0.5 * form.ks * np.sum(d * d, axis=-1) + U_rot_spring


def spring_energy(geo: Geometry, ks: float, kr: float) -> np.ndarray:
    """Sensor spring energy 1/2 ks |d|^2 + kr (1 - cos theta) [J], (...)."""
    d = geo.p_G - geo.p[..., 1, :]
    return 0.5 * ks * np.sum(d * d, axis=-1) + orientation_potential(
        geo.R_G, geo.R[..., 1, :, :], kr
    )


def predicted_dissipation(form: LyapunovForm, xdot: np.ndarray) -> np.ndarray:
    """The paper's dV/dt [W], (...): PP (4.46) -xd1^T Kv xd1 - xd2^T Kv xd2; PF (4.59)
    -xd1^T Kv xd1. xdot: tool twists (..., 2, 6); each xd^T Kv xd includes kv_rot |w|^2."""
    g = form.gains
    kv6 = np.concatenate([g.kv, np.full(3, g.kv_rot)])
    per_arm = np.sum(kv6 * xdot * xdot, axis=-1)  # (..., 2)
    if form.strategy == "pf":
        return -per_arm[..., 0]
    return -(per_arm[..., 0] + per_arm[..., 1])


def reference_power(
    form: LyapunovForm, geo: Geometry, sp: Setpoint, twists: np.ndarray, F_d_dot: np.ndarray
) -> np.ndarray:
    """P_ref = dV/dt at frozen state [W], (...): the power the moving targets put in (THEORY
    section 7). sp: the moved setpoint; twists (..., 2, 6): its targets' twists; F_d_dot
    (..., 6): dF_d/dt.

    Per position-controlled arm i, W_i^K . xdot_id with W_i^K = [Kp (p_id - p_i);
    -kp_rot/2 vee(R_i R_id^T - R_id R_i^T)], the stiffness part of its PD wrench (PP: both
    arms; PF: the leader). PF also books its V's explicit dependence on F_d through F* and s*:
    d/dt [1/2 ks |w - s*|^2 - F*^T (p_G - p_G,home)] = -dF*/dt . (w - s* + p_G - p_G,home).
    """
    g = form.gains
    arms = (0,) if form.strategy == "pf" else (0, 1)
    P = np.zeros(np.shape(geo.p_G)[:-1])
    for i in arms:
        p_d, R_d = sp.p_d[..., i, :], sp.R_d[..., i, :, :]
        force = g.kp * (p_d - geo.p[..., i, :])
        torque = orientation_torque(geo.R[..., i, :, :], R_d, g.kp_rot)
        tw = twists[..., i, :]
        P = P + np.sum(force * tw[..., :3], axis=-1) + np.sum(torque * tw[..., 3:], axis=-1)
    if form.strategy == "pf":
        F_star = form.force_star(sp.F_d)[..., :3]
        F_star_dot = form.force_star(F_d_dot)[..., :3]
        d = geo.p_G - geo.p[..., 1, :]
        lever = -d - F_star / form.ks + geo.p_G - form.p_G_home  # w - s* + p_G - p_G,home
        P = P - np.sum(F_star_dot * lever, axis=-1)
    return P
