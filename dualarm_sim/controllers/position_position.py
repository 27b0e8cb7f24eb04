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

    vectorised = True
    name = "pp"
    description = "position-position: operational-space PD + gravity compensation on both arms"

    def law(self, state: ArmsState, setpoint: Setpoint) -> np.ndarray:
        g = self.gains  # both arms at once: the arm axis broadcasts like a batch axis
        return pd_wrench(
            state.p, state.R, state.xdot, setpoint.p_d, setpoint.R_d,
            g.kp, g.kv, g.kp_rot, g.kv_rot,
        )  # fmt: skip
