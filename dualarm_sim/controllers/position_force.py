"""Position-force (PF) cooperation: leader PD, follower proportional force control.

Leader as PP, paper (4.12). Follower, paper (4.47), on the measured sensor wrench:

    tau_2 = J_2^T Kf (F_d - F_c) + g_2(q_2),   F_c = -F_s   (THEORY section 1)

No follower velocity feedback by default (the paper's law: the follower is damped only through
the load). ``follower_kv`` / ``follower_kv_rot`` add optional follower damping
``-D_f xdot_2``, a separate, named option that the energy monitor books as a known power term.
"""

from __future__ import annotations

import numpy as np

from dualarm_sim.controllers.base import ArmsState, Controller
from dualarm_sim.controllers.laws import force_wrench, pd_wrench
from dualarm_sim.controllers.references import Setpoint


class PositionForce(Controller):
    """PF: leader PD to its target, follower force-P on the sensed wrench; V per THEORY 4."""

    vectorised = True
    name = "pf"
    lyapunov = "pf"
    description = "position-force: leader PD, follower proportional force control (paper (4.47))"

    def law(self, state: ArmsState, setpoint: Setpoint) -> np.ndarray:
        g = self.gains
        W = pd_wrench(
            state.p, state.R, state.xdot, setpoint.p_d, setpoint.R_d,
            g.kp, g.kv, g.kp_rot, g.kv_rot,
        )  # fmt: skip  # the follower's row is replaced by the force law below
        F_c = -state.F_s
        W[..., 1, :] = force_wrench(F_c, setpoint.F_d, g.kf)
        if g.follower_kv or g.follower_kv_rot:
            damping = np.concatenate([np.full(3, g.follower_kv), np.full(3, g.follower_kv_rot)])
            W[..., 1, :] -= damping * state.xdot[..., 1, :]
        return W
