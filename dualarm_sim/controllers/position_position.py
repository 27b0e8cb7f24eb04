"""Position-position (PP) cooperation: operational-space PD on both arms, paper (4.12)-(4.13).

    tau_i = J_i^T ( Kp (x_id - x_i) - Kv xdot_i ) + g_i(q_i),   i = 1 (leader), 2 (follower)

with the 6-D pose error of THEORY section 3 (orientation from the potential
kp_rot/2 tr(I - R_d^T R)). g_i is added by MuJoCo's gravity compensation (see base.py).
"""

from __future__ import annotations

import numpy as np

from dualarm_sim.controllers.base import ArmsState, Controller
from dualarm_sim.controllers.laws import pd_wrench
from dualarm_sim.controllers.references import Setpoint


class PositionPosition(Controller):
    """PP: both arms PD-controlled to their tool targets; V is paper (4.44)."""

    name = "pp"
    description = "position-position: operational-space PD + gravity compensation on both arms"

    def law(self, state: ArmsState, setpoint: Setpoint) -> np.ndarray:
        g = self.gains
        W = np.empty((2, 6))
        targets = ((setpoint.p_1d, setpoint.R_1d), (setpoint.p_2d, setpoint.R_2d))
        for i, (p_d, R_d) in enumerate(targets):
            W[i] = pd_wrench(
                state.p[i], state.R[i], state.xdot[i], p_d, R_d, g.kp, g.kv, g.kp_rot, g.kv_rot
            )
        return W
