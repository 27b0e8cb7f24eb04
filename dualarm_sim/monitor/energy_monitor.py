"""The energy monitor: V(t), measured dV/dt, the power balance, every physics step.

It observes the state after each step on a scratch MjData (after mj_step, ``data``'s derived
quantities still describe the pre-step state, MUJOCO_NOTES) with mj_fwdPosition +
mj_fwdVelocity, which never run the control callback. It never actuates.

Power balance at each state x_k (THEORY section 4):

    measured dV/dt = predicted + known + residual

* predicted: the paper's -xd1^T Kv xd1 - xd2^T Kv xd2 (PP, (4.46)) or -xd1^T Kv xd1 (PF, (4.59)).
* known: every other power term the model knows, each weighted like its arm's kinetic energy
  in V (PF: 1/(1+kf) on the follower): joint damping -qd^T B qd, actuator saturation
  qd^T (clamped - commanded), follower damping (PF option), injected power (testing), and in
  sampled mode the zero-order-hold term qd^T (tau_held - tau_law(x)).
* residual: what the V formula does not explain (integration error, unmodelled power such as
  a wrong gravity model).

measured dV/dt uses a five-point stencil (fourth order, like RK4; a trapezoid would be O(h^2)
and hide RK4's accuracy, MUJOCO_NOTES), centred where possible and one-sided at the ends. All
five values are evaluated against the setpoint of the step being audited, so a setpoint jump
does not enter the derivative; it is booked as ``P_setpoint`` = (V_after - V_before) / h at
the jump step, and stencils that straddle a jump (the dynamics have a kink there) are left out
of the audit statistics (``audited`` is False there).
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from dualarm_sim.controllers.base import Controller, ControlOutput
from dualarm_sim.controllers.references import References
from dualarm_sim.monitor.lyapunov import (
    Geometry,
    LyapunovForm,
    potential,
    predicted_dissipation,
    spring_energy,
)
from dualarm_sim.scene import Scene

MONITOR_FIELDS: tuple[tuple[str, int], ...] = (
    ("V", 1),
    ("V_kinetic", 1),
    ("V_potential", 1),
    ("dVdt", 1),
    ("dVdt_predicted", 1),
    ("P_joint_damping", 1),
    ("P_saturation", 1),
    ("P_follower_damping", 1),
    ("P_injected", 1),
    ("P_sampling", 1),
    ("P_setpoint", 1),
    ("P_known", 1),
    ("residual", 1),
    ("energy_mujoco_kinetic", 1),
    ("energy_mujoco_spring", 1),
    ("V_spring", 1),
    ("kinetic_joint_space", 1),
)
_POWER_TERMS = ("P_joint_damping", "P_saturation", "P_follower_damping", "P_injected", "P_sampling")

# Five-point first-derivative stencils (multiply by 1/(12 h)), indexed by the position of the
# audited sample in its window of five: one-sided at the ends, central in the middle.
_STENCILS = np.array(
    [
        [-25.0, 48.0, -36.0, 16.0, -3.0],
        [-3.0, -10.0, 18.0, -6.0, 1.0],
        [1.0, -8.0, 0.0, 8.0, -1.0],
        [-1.0, 6.0, -18.0, 10.0, 3.0],
        [3.0, -16.0, 36.0, -48.0, 25.0],
    ]
)


@dataclass
class MonitorSeries:
    """All monitor series, one row per state k = 0..n (t_k = k h). Arrays of shape (n+1,)
    unless noted; powers [W], energies [J]. ``audited``: bool, the step enters the audit.
    ``speed``: (n+1, 2, 2) tool linear [m/s] and angular [rad/s] speed per arm.
    ``p_tool``: (n+1, 2, 3) tool positions [m]. ``saturated``: (n+1,) bool, any joint clamped."""

    t: np.ndarray
    fields: dict[str, np.ndarray]
    audited: np.ndarray
    speed: np.ndarray
    p_tool: np.ndarray
    saturated: np.ndarray


class EnergyMonitor:
    """Computes V, dV/dt and the power balance of one run, streaming with a two-step lag.

    ``observe(data, k)`` takes the state after k steps; ``ready()`` then yields the indices
    whose dV/dt is final (k - 2 while running, everything after ``finish()``).
    """

    def __init__(
        self,
        scene: Scene,
        controller: Controller,
        references: References,
        form: LyapunovForm,
        *,
        n_steps: int,
        sampled: bool,
    ) -> None:
        self.scene = scene
        self.model = scene.model
        self.controller = controller
        self.references = references
        self.form = form
        self.sampled = sampled
        self.h = float(self.model.opt.timestep)
        self.scratch = mujoco.MjData(self.model)
        n = n_steps + 1
        self.n = n
        self.fields = {name: np.zeros(n) for name, _ in MONITOR_FIELDS}
        self.t = np.arange(n) * self.h
        self.segment = np.zeros(n, dtype=int)
        self.audited = np.zeros(n, dtype=bool)
        self.speed = np.zeros((n, 2, 2))
        self.p_tool = np.zeros((n, 2, 3))
        self.saturated = np.zeros(n, dtype=bool)
        self._geo: list[Geometry | None] = [None] * n
        self._kin_w = np.zeros(n)
        self._last = -1  # last observed index
        self._emitted = 0  # next index to emit
        self._finished = False
        w1, w2 = form.kinetic_weights
        scene_dofs = (scene.leader.dof_adr, scene.follower.dof_adr)
        self._w_dof = np.zeros(self.model.nv)
        for w, dofs in zip((w1, w2), scene_dofs, strict=True):
            self._w_dof[dofs] = w
        self._damping = self.model.dof_damping.copy()
        self._limit = np.zeros(self.model.nv)
        for arm in scene.arms:
            self._limit[arm.dof_adr] = arm.torque_limit
        self._gravity_mass = self.model.body_mass.copy()

    # -- per-state evaluation ---------------------------------------------------------------
    def observe(self, data: mujoco.MjData, k: int) -> ControlOutput:
        """Evaluate the state after k steps (k = 0 is the initial state).

        Returns the control law's output at that state (the runner logs it); also kept as
        ``last_output`` with ``last_tau`` (applied joint torque incl. gravity compensation,
        after clamping, (nv,) [N m]) and ``last_saturated`` ((nv,) bool).
        """
        m, s, f = self.model, self.scratch, self.fields
        s.qpos[:] = data.qpos
        s.qvel[:] = data.qvel
        s.time = data.time
        mujoco.mj_fwdPosition(m, s)
        mujoco.mj_fwdVelocity(m, s)
        mujoco.mj_energyPos(m, s)
        mujoco.mj_energyVel(m, s)
        seg = self.references.index_at(k * self.h)
        self.segment[k] = seg
        sp = self.references.setpoints[seg]
        out = self.controller.evaluate(m, s, sp)
        st = out.state
        geo = Geometry(p=st.p, R=st.R, p_G=st.p_G, R_G=st.R_G)
        self._geo[k] = geo
        qd = st.qvel
        Mqd = np.empty(m.nv)
        mujoco.mj_mulM(m, s, Mqd, qd)
        kin = 0.5 * qd * Mqd  # per-dof contributions; block-diagonal M -> exact per arm
        self._kin_w[k] = float(self._w_dof @ kin)
        U = potential(self.form, geo, sp)
        f["V_kinetic"][k] = self._kin_w[k]
        f["V_potential"][k] = U
        f["V"][k] = self._kin_w[k] + U
        f["kinetic_joint_space"][k] = float(kin.sum())
        f["V_spring"][k] = spring_energy(geo, self.form.ks, self.form.kr)
        # MuJoCo's own energies: kinetic, and potential minus gravity = tendon springs.
        U_grav = -float(self._gravity_mass @ (s.xipos @ m.opt.gravity))
        f["energy_mujoco_kinetic"][k] = s.energy[1]
        f["energy_mujoco_spring"][k] = s.energy[0] - U_grav
        # Power balance.
        wq = self._w_dof * qd
        f["dVdt_predicted"][k] = predicted_dissipation(self.form, st.xdot)
        g = self.controller.gains
        f["P_joint_damping"][k] = -float(wq @ (self._damping * qd))
        f["P_injected"][k] = g.joint_power_injection * float(wq @ qd)
        if self.form.strategy == "pf" and (g.follower_kv or g.follower_kv_rot):
            v2 = st.xdot[1]
            f["P_follower_damping"][k] = -self.form.kinetic_weights[1] * (
                g.follower_kv * float(v2[:3] @ v2[:3]) + g.follower_kv_rot * float(v2[3:] @ v2[3:])
            )
        tau_law = out.tau
        tau_cmd = tau_law
        if self.sampled:
            tau_cmd = np.zeros(m.nv)
            for arm in self.scene.arms:
                tau_cmd[arm.dof_adr] = data.ctrl[arm.ctrl_adr]
            f["P_sampling"][k] = float(wq @ (tau_cmd - tau_law))
        total = tau_cmd + s.qfrc_gravcomp
        clamped = np.clip(total, -self._limit, self._limit)
        self.last_output, self.last_tau, self.last_saturated = out, clamped, clamped != total
        self.saturated[k] = bool(np.any(self.last_saturated))
        f["P_saturation"][k] = float(wq @ (clamped - total))
        f["P_known"][k] = sum(f[name][k] for name in _POWER_TERMS)
        for i in range(2):
            self.speed[k, i, 0] = np.linalg.norm(st.xdot[i, :3])
            self.speed[k, i, 1] = np.linalg.norm(st.xdot[i, 3:])
        self.p_tool[k] = st.p
        if k > 0 and self.segment[k] != self.segment[k - 1]:
            U_before = potential(self.form, geo, self.references.setpoints[self.segment[k - 1]])
            f["P_setpoint"][k] = (U - U_before) / self.h
        self._last = k
        return out

    # -- derivative and audit ---------------------------------------------------------------
    def _V_against(self, j: int, seg: int) -> float:
        if self.segment[j] == seg:
            return float(self.fields["V"][j])
        geo = self._geo[j]
        assert geo is not None
        return float(self._kin_w[j] + potential(self.form, geo, self.references.setpoints[seg]))

    def _finalise(self, k: int) -> None:
        last = self._last
        lo = min(max(k - 2, 0), max(last - 4, 0))
        window = range(lo, min(lo + 5, last + 1))
        seg = self.segment[k]
        if len(window) < 5:  # fewer than five states in the whole run
            dV = np.gradient([self._V_against(j, seg) for j in window], self.h)
            dVdt = float(dV[k - lo])
            smooth = False
        else:
            values = np.array([self._V_against(j, seg) for j in window])
            dVdt = float(_STENCILS[k - lo] @ values) / (12.0 * self.h)
            smooth = bool(np.all(self.segment[lo : lo + 5] == seg))
        f = self.fields
        f["dVdt"][k] = dVdt
        f["residual"][k] = dVdt - f["dVdt_predicted"][k] - f["P_known"][k]
        self.audited[k] = smooth

    def ready(self) -> range:
        """Indices whose rows are final since the last call; their dV/dt is computed here."""
        upto = self._last + 1 if self._finished else self._last - 1
        start = self._emitted
        for k in range(start, max(upto, start)):
            self._finalise(k)
        self._emitted = max(upto, start)
        return range(start, self._emitted)

    def finish(self) -> None:
        """No more states are coming (end of run, divergence or interrupt)."""
        self._finished = True

    def row(self, k: int) -> np.ndarray:
        """The /monitor row of state k, fields in MONITOR_FIELDS order, (len(MONITOR_FIELDS),)."""
        return np.array([self.fields[name][k] for name, _ in MONITOR_FIELDS])

    def series(self) -> MonitorSeries:
        """Everything observed so far (truncated to the observed states)."""
        n = self._last + 1
        return MonitorSeries(
            t=self.t[:n],
            fields={name: v[:n] for name, v in self.fields.items()},
            audited=self.audited[:n],
            speed=self.speed[:n],
            p_tool=self.p_tool[:n],
            saturated=self.saturated[:n],
        )
