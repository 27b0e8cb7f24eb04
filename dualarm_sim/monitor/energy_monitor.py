"""The energy monitor: V(t), measured dV/dt, the power balance, every physics step.

It observes each post-step state on a scratch MjData (mj_step leaves ``data``'s derived
quantities at the pre-step state, MUJOCO_NOTES) with mj_fwdPosition + mj_fwdVelocity.

Power balance at each state x_k (THEORY section 4):

    measured dV/dt = predicted + known + residual

* predicted: the paper's -xd1^T Kv xd1 - xd2^T Kv xd2 (PP, (4.46)) or -xd1^T Kv xd1 (PF, (4.59)).
* known: every other power term the model knows, each weighted like its arm's kinetic energy
  in V (PF: 1/(1+kf) on the follower): joint damping -qd^T B qd, actuator saturation
  qd^T (clamped - commanded), follower damping (PF option), injected power (testing), and in
  sampled mode the zero-order-hold term qd^T (tau_held - tau_law(x)), and the reference power
  P_ref of moving targets (THEORY section 7: dV/dt at frozen state; V and the law at state k
  use the targets at t_k, as the in-step law does at each stage's time), and the constraint
  power qd^T qfrc_constraint of joint friction loss and joint limits (computed only at states
  with an active constraint, from the law's torque there, or the held torque in sampled mode).
* residual: what the V formula does not explain (integration error, unmodelled power such as
  a wrong gravity model).

``dKdt``, the rate of change of V's kinetic part, is the gross power exchanged between motion
and the potentials; the verdict uses it to scale the residual (it is never zero while anything
moves, unlike the dissipation, which is zero for an undamped system).

measured dV/dt uses a five-point stencil (fourth order, like RK4; a trapezoid would be O(h^2)
and hide RK4's accuracy, MUJOCO_NOTES), centred where possible and one-sided at the ends of
a smooth interval. All five values are evaluated against the setpoint of the step being
audited, so a setpoint jump does not enter the derivative; it is booked as ``P_setpoint`` =
(V_after - V_before) / h at the jump step, and stencils that straddle a jump (the dynamics have
a kink there) are left out of the audit statistics (``audited`` is False there). So are
stencils across a change in the number of active constraints (a joint limit engaging or
releasing).

In sampled mode the applied torque jumps at every sample, so dV/dt has a kink there too: each
stencil stays inside one hold interval (the steps with the same held torque; state k belongs to
the interval of step k - 1, whose torque it is audited with). An interval shorter than four
physics steps leaves its states out of this audit: give the physics at least four steps per
control period (e.g. 0.25 ms steps for a 1 kHz controller) to audit inside each hold; the
verdict's per-period audit of V at the sample instants (THEORY section 8,
`monitor/evidence.py`) covers every period either way.

Memory: with ``keep_series=False`` (CLI runs) the per-state arrays are a bounded window (the
block being filled and the four states the stencils reach back to); rows are dropped once
`ready` has handed them out (the series live in the MCAP, the verdict's statistics accumulate
per block, monitor/statistics.py). Index them through `local(rows)`. ``keep_series=True``
keeps every state (``series()``; rows then sit at their state index).

Cost: per step, only what needs MuJoCo (kinematics, Jacobians, M qd, gravity compensation,
energies) is copied into block buffers; the law at each state, V and the powers are numpy over
whole blocks (`_reference`). The compiled feed (`observe_rows`) brings those per-state
quantities computed in C inside the step (native/src/monitor_plugin.c): `_from_audit` copies
them, ~5-14x cheaper per block (benchmarks/bench_monitor_block.py), and redoes in numpy only
the states the C audit cannot book; the numpy path is the reference (test_compiled_monitor.py).
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from dualarm_sim.controllers.base import ArmsState, Controller
from dualarm_sim.controllers.laws import spring_wrench
from dualarm_sim.controllers.measure import frames_into, jacobians
from dualarm_sim.controllers.references import References, Setpoint
from dualarm_sim.monitor.lyapunov import (
    Geometry,
    LyapunovForm,
    potential,
    predicted_dissipation,
    reference_power,
    spring_energy,
)
from dualarm_sim.native.backend import actuation_scratch
from dualarm_sim.native.mjcf import flat_setpoint
from dualarm_sim.native.monitor_mjcf import AUDIT_SCALARS, SensorLayout
from dualarm_sim.scene import Scene

MONITOR_FIELDS: tuple[tuple[str, int], ...] = (
    ("V", 1),
    ("V_kinetic", 1),
    ("V_potential", 1),
    ("dVdt", 1),
    ("dVdt_predicted", 1),
    ("dKdt", 1),
    ("P_joint_damping", 1),
    ("P_saturation", 1),
    ("P_follower_damping", 1),
    ("P_injected", 1),
    ("P_sampling", 1),
    ("P_setpoint", 1),  # a jump of V at a setpoint step, as power over that step
    ("P_known", 1),
    ("residual", 1),
    ("audited", 1),
    ("energy_mujoco_kinetic", 1),
    ("energy_mujoco_spring", 1),
    ("V_spring", 1),
    ("kinetic_joint_space", 1),
    ("P_ref", 1),  # power the moving targets put into V (THEORY section 7); 0 at rest
    ("P_constraint", 1),  # qd . qfrc_constraint: joint friction loss and joint limits
)
_POWER_TERMS = (
    "P_joint_damping", "P_saturation", "P_follower_damping", "P_injected", "P_sampling", "P_ref",
    "P_constraint",
)  # fmt: skip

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
    """All monitor series, one row per observed state k (t_k = k h). Arrays (n,) unless noted;
    powers [W], energies [J]. ``audited``: bool, the step enters the audit statistics.
    ``speed``: (n, 2, 2) tool linear [m/s] and angular [rad/s] speed per arm.
    ``p_tool``: (n, 2, 3) tool positions [m]. ``saturated``: (n,) bool, any joint clamped."""

    t: np.ndarray
    fields: dict[str, np.ndarray]
    audited: np.ndarray
    speed: np.ndarray
    p_tool: np.ndarray
    saturated: np.ndarray


class EnergyMonitor:
    """Computes V, dV/dt and the power balance of one run, block by block.

    ``observe(data, k)`` takes the state after k steps (k = 0..n_steps, in order); ``ready()``
    returns the indices whose rows became final since the last call (while running, a block
    at a time, two steps behind the last processed state; everything after ``finish()``).

    Rows of the per-state arrays are states ``base..base + len - 1`` (``base`` is 0 unless
    the window is bounded, ``keep_series=False``): use ``local(rows)`` to slice them.

    Besides the monitor fields it keeps, per state, what the run's /control topic logs: the
    law's wrenches ``W`` (n, 2, 6) [N, N m], the sensed wrench ``F_s`` (n, 6), the applied joint
    torque incl. gravity compensation after clamping ``tau`` (n, nv) [N m], per-joint
    saturation ``saturated_joint`` (n, nv), tool poses, ``qpos`` and ``qvel``.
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
        block_steps: int = 500,
        keep_series: bool = True,
    ) -> None:
        self.scene = scene
        self.model = m = scene.model
        self.controller = controller
        self.references = references
        self.form = form
        self.sampled = sampled
        self.h = float(m.opt.timestep)
        self.scratch = mujoco.MjData(m)
        self.keep_series = keep_series
        self.base = 0  # state index of row 0 of the per-state arrays
        self.setpoint_jumps: list[tuple[float, float]] = []  # (t [s], jump of V [J])
        self.n_saturated = 0  # states after the first with a clamped joint torque
        # A bounded window holds a block, the rows not yet final and their look-behind;
        # twice that, so that dropping old rows (a copy) happens once per block.
        n = n_steps + 1 if keep_series else min(n_steps + 1, 2 * block_steps + 16)
        nv = m.nv
        self.t = np.zeros(n)  # [s] time of each row's state, k h
        self.fields = {name: np.zeros(n) for name, _ in MONITOR_FIELDS if name != "audited"}
        self.segment = np.zeros(n, dtype=int)
        # active constraint rows (nefc) per state: a limit engaging or releasing is a kink in
        # the dynamics, so stencils across a change are left out of the audit, like jumps
        self.n_constraints = np.zeros(n, dtype=int)
        self.hold = np.zeros(n, dtype=int)  # hold-interval id of each state (sampled mode)
        self.audited = np.zeros(n, dtype=bool)
        self.speed = np.zeros((n, 2, 2))
        self.saturated = np.zeros(n, dtype=bool)
        self.saturated_joint = np.zeros((n, nv), dtype=bool)
        self.p = np.zeros((n, 2, 3))
        self.R = np.zeros((n, 2, 3, 3))
        self.p_G = np.zeros((n, 3))
        self.R_G = np.zeros((n, 3, 3))
        self.qpos = np.zeros((n, m.nq))
        self.qvel = np.zeros((n, nv))
        self.W = np.zeros((n, 2, 6))
        self.F_s = np.zeros((n, 6))
        self.tau = np.zeros((n, nv))
        # [N, N m] per row: the wrench the law's held output was computed from (sampled mode;
        # written by the runner, NaN until then)
        self.seen = np.full((n, 6), np.nan)
        self._kin_w = np.zeros(n)
        # Per-block buffers of what only MuJoCo can compute.
        B = block_steps
        self._block = B
        self._J = np.zeros((B, 2, 6, nv))
        self._Mqd = np.zeros((B, nv))
        self._gravcomp = np.zeros((B, nv))
        self._ctrl = np.zeros((B, nv))
        self._energy = np.zeros((B, 2))
        self._xipos = np.zeros((B, m.nbody, 3))
        self._qfrc_con = np.zeros((B, nv))
        # the monitor sensor's audit columns per block row (observe_rows; monitor_plugin.c),
        # laid out by `_audit_layout` at the first rows; _has_audit: the row came with them
        self._audit = np.zeros((B, 0))
        self._audit_fields: dict[str, slice] | None = None
        self._has_audit = np.zeros(B, dtype=bool)
        self._flat_setpoints = np.stack([flat_setpoint(sp) for sp in references.setpoints])
        self.n_from_audit = 0  # states whose per-state quantities are the C audit's
        self.n_recomputed = 0  # of those, states the numpy reference redid (`_process`)
        self._block_start = 0  # first state index in the block buffers
        self._observed = 0  # states observed so far
        self._processed = 0  # states whose per-state quantities are computed
        self._emitted = 0  # states returned by ready()
        self._finished = False
        self._previous_ctrl = np.zeros(nv)
        self._act = np.concatenate([scene.leader.actuator_ids, scene.follower.actuator_ids])
        self._limited = np.flatnonzero(m.jnt_limited)  # joints whose limit can engage
        self._dof_adr = np.concatenate([scene.leader.dof_adr, scene.follower.dof_adr])
        w1, w2 = form.kinetic_weights
        self._w_dof = np.zeros(nv)
        self._w_dof[scene.leader.dof_adr] = w1
        self._w_dof[scene.follower.dof_adr] = w2
        self._damping = m.dof_damping.copy()
        self._limit = np.full(nv, np.inf)
        for arm in scene.arms:
            self._limit[arm.dof_adr] = arm.torque_limit
        self._mass = m.body_mass.copy()
        self._gravity = m.opt.gravity.copy()

    # -- per step: only what needs MuJoCo ---------------------------------------------------
    def observe(self, data: mujoco.MjData, k: int) -> None:
        """Capture the state after k steps (k = 0 is the initial state)."""
        if k != self._observed:
            raise ValueError(
                f"states must be observed in order: expected {self._observed}, got {k}"
            )
        m, s = self.model, self.scratch
        b = k - self._block_start
        if k - self.base == len(self.segment):
            self._make_room()
        r = k - self.base  # row of state k
        s.qpos[:] = data.qpos
        s.qvel[:] = data.qvel
        mujoco.mj_fwdPosition(m, s)
        mujoco.mj_fwdVelocity(m, s)
        mujoco.mj_energyPos(m, s)
        mujoco.mj_energyVel(m, s)
        self.t[r] = k * self.h
        self.qpos[r] = s.qpos
        self.qvel[r] = s.qvel
        frames_into(s, self.scene, self.p[r], self.R[r], self.p_G[r], self.R_G[r])
        jacobians(m, s, self.scene, out=self._J[b])
        mujoco.mj_mulM(m, s, self._Mqd[b], s.qvel)
        self._gravcomp[b] = s.qfrc_gravcomp
        # MuJoCo's energies: kinetic, and potential minus gravity = the tendon springs.
        self._energy[b] = s.energy  # potential (gravity + tendon springs), kinetic
        self._xipos[b] = s.xipos  # the gravity potential is taken off per block
        self.segment[r] = self.references.index_at(k * self.h)
        self._qfrc_con[b] = 0.0
        self.n_constraints[r] = s.nefc
        if s.nefc:  # friction loss or a joint at its limit: the constraint force needs the law
            self._constraint_force(data, k, b)
        if self.sampled:
            # The arms' actuator force (ctrl of the python backend's motors, the plugin's held
            # output on the compiled one) is the torque held during step k - 1; state 0 gets
            # step 0's (below).
            ctrl = self._ctrl[b]
            ctrl[self._dof_adr] = data.actuator_force[self._act]
            if k == 1:
                self._ctrl[b - 1] = ctrl
            elif k > 1:
                self.hold[r] = self.hold[r - 1] + int(np.any(ctrl != self._previous_ctrl))
            self._previous_ctrl = ctrl.copy()
        self._has_audit[b] = False  # the block is computed by the numpy reference
        self._observed = k + 1
        if b + 1 == self._block:
            self._process()

    def _constraint_force(self, data: mujoco.MjData, k: int, b: int) -> None:
        """qfrc_constraint at state k (scratch holds its kinematics): the actuation the state
        gets (the law at state k and its time; the held torque in sampled mode), then MuJoCo's
        acceleration and constraint stages. Never touches ``data``'s state."""
        m, s = self.model, self.scratch
        seg = int(self.segment[k - self.base])
        sp = None if self.sampled else self.references.setpoint_at(k * self.h, seg)
        if actuation_scratch(m, data, s, sp):
            pass  # the compiled law: its plugin computes the actuation (native/backend.py)
        elif sp is None:
            s.ctrl[:] = data.ctrl
        else:
            self.controller.write(s, self.controller.evaluate(m, s, sp).tau)
        mujoco.mj_fwdActuation(m, s)
        mujoco.mj_fwdAcceleration(m, s)
        mujoco.mj_fwdConstraint(m, s)
        self._qfrc_con[b] = s.qfrc_constraint

    def observe_rows(
        self, rows: np.ndarray, k: int, layout: SensorLayout, data: mujoco.MjData | None = None
    ) -> None:
        """Capture states k .. k + len(rows) - 1 from monitor-sensor rows (n, layout.dim).

        The compiled path of `observe` (monitor/in_step.py): the rows hold what `observe` reads
        from its scratch MjData and the audit's per-state quantities (W, V's parts, the booked
        powers...), computed in C inside the step (native/src/monitor_plugin.c), which the
        block step copies instead of recomputing (`_process`). ``data``: the
        live data (its plugin state gives the actuation at a state with an active constraint;
        None: the scratch data's own, i.e. the law's setpoint written there, continuous mode).
        """
        if k != self._observed:
            raise ValueError(
                f"states must be observed in order: expected {self._observed}, got {k}"
            )
        f, nv, done = layout.fields, self.model.nv, 0
        while done < len(rows):
            b = k + done - self._block_start
            c = min(len(rows) - done, self._block - b)
            while k + done + c - self.base > len(self.segment):
                self._make_room()  # as observe: drop what no stencil needs, or grow
            j0 = k + done - self.base  # window row of state k + done
            r, ks = rows[done : done + c], slice(j0, j0 + c)
            self.qpos[ks] = r[:, f["qpos"]]
            self.qvel[ks] = r[:, f["qvel"]]
            self.p[ks] = r[:, f["p"]].reshape(c, 2, 3)
            self.R[ks] = r[:, f["R"]].reshape(c, 2, 3, 3)
            self.p_G[ks] = r[:, f["p_G"]]
            self.R_G[ks] = r[:, f["R_G"]].reshape(c, 3, 3)
            self._J[b : b + c] = r[:, f["J"]].reshape(c, 2, 6, nv)
            self._Mqd[b : b + c] = r[:, f["Mqd"]]
            self._gravcomp[b : b + c] = r[:, f["gravcomp"]]
            self._energy[b : b + c] = r[:, f["energy"]]
            self._xipos[b : b + c] = r[:, f["xipos"]].reshape(c, -1, 3)
            if self._audit_fields is None:
                self._audit_layout(layout)
            self._audit[b : b + c] = r[:, layout.audit]  # the audit's columns, computed in C
            self._has_audit[b : b + c] = True
            if self.sampled:
                ctrl = self._ctrl[b : b + c]
                ctrl[:, self._dof_adr] = r[:, f["actuator_force"]][:, self._act]
                # as observe, for the whole chunk at once: state 0 gets step 0's torque; from
                # state 2 on, a new hold interval wherever the held torque changed
                previous = np.concatenate([self._previous_ctrl[None], ctrl[:-1]])
                changed = np.any(ctrl != previous, axis=1)
                j0 = k + done  # state of the chunk's first row
                if j0 <= 1 < j0 + c:
                    self._ctrl[b + 1 - j0 - 1] = ctrl[1 - j0]
                i0 = max(2 - j0, 0)  # first row whose state is >= 2
                if i0 < c:
                    w = j0 + i0 - self.base
                    self.hold[w : w + c - i0] = self.hold[w - 1] + np.cumsum(changed[i0:])
                self._previous_ctrl = ctrl[-1].copy()
            self._rows_constraints(r, f, k + done, b, data)
            t = np.arange(k + done, k + done + c) * self.h
            self.t[ks] = t
            self.segment[ks] = self.references.index_at(t)
            done += c
            self._observed = k + done
            if b + c == self._block:
                self._process()

    def _audit_layout(self, layout: SensorLayout) -> None:
        """Block buffer and offsets of the audit's columns of ``layout`` (relative to its
        first, ``sp``)."""
        a = layout.audit
        self._audit = np.zeros((self._block, a.stop - a.start))
        self._audit_fields = {
            name: slice(sl.start - a.start, sl.stop - a.start)
            for name, sl in layout.fields.items()
            if sl.start >= a.start
        }

    def _rows_constraints(
        self, r: np.ndarray, f: dict[str, slice], k0: int, b0: int, data: mujoco.MjData | None
    ) -> None:
        """Constraint rows of states k0.. from sensor rows ``r``: contact is off in every scene
        (models/scene.xml), so a constraint is a friction loss (the runner keeps models with
        friction on the Python path) or a limited joint at its limit; only states with a joint
        at its limit are evaluated like `observe` does (fwdPosition on the scratch data for
        nefc, then `_constraint_force`), the rest have none."""
        m, s = self.model, self.scratch
        n = len(r)
        self._qfrc_con[b0 : b0 + n] = 0.0
        w0 = k0 - self.base  # window row of state k0
        self.n_constraints[w0 : w0 + n] = 0
        lim = self._limited
        if not lim.size:
            return
        q = r[:, f["qpos"]][:, m.jnt_qposadr[lim]]
        lo, hi = m.jnt_range[lim, 0], m.jnt_range[lim, 1]
        margin = m.jnt_margin[lim]
        near = np.any((q - lo < margin) | (hi - q < margin), axis=1)
        for i in np.flatnonzero(near):
            s.qpos[:] = r[i, f["qpos"]]
            s.qvel[:] = r[i, f["qvel"]]
            mujoco.mj_fwdPosition(m, s)
            mujoco.mj_fwdVelocity(m, s)
            self.n_constraints[w0 + i] = s.nefc
            if s.nefc:
                self._constraint_force(s if data is None else data, k0 + int(i), b0 + int(i))

    def _per_state(self) -> list[np.ndarray]:
        """Every per-state array (rows = states base..)."""
        return [
            *self.fields.values(), self.t, self.segment, self.n_constraints, self.hold,
            self.audited, self.speed,
            self.saturated, self.saturated_joint, self.p, self.R, self.p_G, self.R_G,
            self.qpos, self.qvel, self.W, self.F_s, self.tau, self.seen, self._kin_w,
        ]  # fmt: skip

    def _make_room(self) -> None:
        """The window is full: drop the rows no stencil or caller needs any more (those
        before the first row not yet handed out, minus the stencils' reach of 4), or, if
        none can go (``keep_series``, or `ready` not called), double the arrays."""
        keep = max(self._emitted - 4, self.base) if not self.keep_series else self.base
        drop = keep - self.base
        arrays = self._per_state()
        if drop > 0:
            for a in arrays:
                a[: len(a) - drop] = a[drop:]  # overlapping copy: numpy buffers it
                # the freed rows as in a fresh array: some fields are written only at some
                # states (P_setpoint at a jump), and a stale row must not reappear later
                a[len(a) - drop :] = 0
            self.seen[len(self.seen) - drop :] = np.nan
            self.base = keep
            return
        grown = [np.concatenate([a, np.zeros_like(a)]) for a in arrays]
        names = list(self.fields)
        self.fields = dict(zip(names, grown[: len(names)], strict=True))
        (
            self.t, self.segment, self.n_constraints, self.hold, self.audited, self.speed,
            self.saturated, self.saturated_joint, self.p, self.R, self.p_G, self.R_G,
            self.qpos, self.qvel, self.W, self.F_s, self.tau, self.seen, self._kin_w,
        ) = grown[len(names) :]  # fmt: skip
        self.seen[len(self.seen) // 2 :] = np.nan  # not written yet

    def local(self, rows: range) -> slice:
        """The rows of states ``rows`` in the per-state arrays (they must be in the window)."""
        if rows.start < self.base and rows.stop > rows.start:
            raise IndexError(f"states {rows.start}.. left the window (it starts at {self.base})")
        return slice(rows.start - self.base, rows.stop - self.base)

    # -- per block: everything else, vectorised ---------------------------------------------
    def _process(self) -> None:
        lo, hi = self._block_start, self._observed
        if hi <= lo:
            return
        nb = hi - lo
        glo = lo  # state index of the block's first state
        lo, hi = lo - self.base, hi - self.base  # rows of the per-state arrays
        if self._audit_fields is not None and self._has_audit[:nb].all():
            self._from_audit(lo, nb)
            # rows whose C audit is not the reference's: booked against another setpoint
            # than the monitor's (the final state after a jump at the last instant), or, in
            # sampled mode, state 0, whose commanded torque is step 0's (known one row later)
            redo = self._audit_mismatch(lo, nb)
            if self.sampled and glo == 0 and not (redo.size and redo[0] == 0):
                redo = np.concatenate([[0], redo])  # (sorted, like flatnonzero's)
            if redo.size:
                self._reference(lo + redo, redo)
            self.n_from_audit += nb
            self.n_recomputed += redo.size
        else:
            self._reference(slice(lo, hi), slice(0, nb))
        qvel = self.qvel[lo:hi]
        f = {name: v[lo:hi] for name, v in self.fields.items()}
        f["P_constraint"][:] = np.sum(self._w_dof * qvel * self._qfrc_con[:nb], axis=1)
        f["P_known"][:] = sum(f[name] for name in _POWER_TERMS)
        self.saturated[lo:hi] = np.any(self.saturated_joint[lo:hi], axis=1)
        first = max(lo, 1 - self.base)  # state 0 has no step before it
        self.n_saturated += int(np.count_nonzero(self.saturated[first:hi]))
        seg = self.segment
        jumps = first + np.flatnonzero(seg[first:hi] != seg[first - 1 : hi - 1])
        for k in jumps.tolist():  # a setpoint jump at state k (vectorised search: no loop)
            U_before = self._U_against(k, self.segment[k - 1])
            jump = (self.fields["V_potential"][k] - U_before) / self.h
            self.fields["P_setpoint"][k] = jump
            self.setpoint_jumps.append(((k + self.base) * self.h, jump * self.h))
        self._processed = glo + nb
        self._block_start = glo + nb

    def _reference(self, rows: slice | np.ndarray, b: slice | np.ndarray) -> None:
        """The per-state quantities of ``rows`` (per-state arrays) from the MuJoCo quantities
        in block rows ``b``, in numpy: the reference (the Python feed's whole blocks; rows the
        C audit cannot give, `_process`). P_constraint, P_known and ``saturated`` follow in
        `_process`."""
        J, Mqd = self._J[b], self._Mqd[b]
        qvel = self.qvel[rows]
        xdot = np.einsum("baij,bj->bai", J, qvel)
        geo = Geometry(p=self.p[rows], R=self.R[rows], p_G=self.p_G[rows], R_G=self.R_G[rows])
        F_s = spring_wrench(geo.p_G, geo.R_G, geo.p[:, 1], geo.R[:, 1], self.form.ks, self.form.kr)
        state = ArmsState(
            p=geo.p, R=geo.R, xdot=xdot, J=J, p_G=geo.p_G, R_G=geo.R_G, F_s=F_s, qvel=qvel
        )
        segs = self.segment[rows]
        t = self.t[rows]
        sp = self.references.gather_at(segs, t)  # targets at each state's own time
        W = self._law(state, sp)
        g = self.controller.gains
        tau_law = np.einsum("baij,bai->bj", J, W) + g.joint_power_injection * qvel
        kin = 0.5 * qvel * Mqd  # per-dof; M is block diagonal, so per-arm sums are exact
        kin_w = kin @ self._w_dof
        U = potential(self.form, geo, sp)
        f = self.fields
        self._kin_w[rows] = kin_w
        f["V_kinetic"][rows] = kin_w
        f["V_potential"][rows] = U
        f["V"][rows] = kin_w + U
        f["kinetic_joint_space"][rows] = kin.sum(axis=1)
        f["V_spring"][rows] = spring_energy(geo, self.form.ks, self.form.kr)
        if self.references.path is not None:
            f["P_ref"][rows] = reference_power(self.form, geo, sp, *self.references.rates(sp, t))
        # MuJoCo's energies: kinetic, and potential minus gravity = the tendon springs.
        U_gravity = -np.einsum("b,kbj,j->k", self._mass, self._xipos[b], self._gravity)
        f["energy_mujoco_kinetic"][rows] = self._energy[b, 1]
        f["energy_mujoco_spring"][rows] = self._energy[b, 0] - U_gravity
        wq = self._w_dof * qvel
        f["dVdt_predicted"][rows] = predicted_dissipation(self.form, xdot)
        f["P_joint_damping"][rows] = -np.sum(wq * self._damping * qvel, axis=1)
        f["P_injected"][rows] = g.joint_power_injection * np.sum(wq * qvel, axis=1)
        if self.form.strategy == "pf" and (g.follower_kv or g.follower_kv_rot):
            v2 = xdot[:, 1]
            f["P_follower_damping"][rows] = -self.form.kinetic_weights[1] * (
                g.follower_kv * np.sum(v2[:, :3] ** 2, axis=1)
                + g.follower_kv_rot * np.sum(v2[:, 3:] ** 2, axis=1)
            )
        tau_cmd = tau_law
        if self.sampled:
            tau_cmd = self._ctrl[b]
            f["P_sampling"][rows] = np.sum(wq * (tau_cmd - tau_law), axis=1)
        total = tau_cmd + self._gravcomp[b]
        clamped = np.clip(total, -self._limit, self._limit)
        f["P_saturation"][rows] = np.sum(wq * (clamped - total), axis=1)
        self.saturated_joint[rows] = clamped != total
        self.tau[rows] = clamped
        self.W[rows] = W
        self.F_s[rows] = F_s
        self.speed[rows, :, 0] = np.linalg.norm(xdot[:, :, :3], axis=2)
        self.speed[rows, :, 1] = np.linalg.norm(xdot[:, :, 3:], axis=2)

    def _from_audit(self, lo: int, nb: int) -> None:
        """The per-state quantities of block rows 0..nb (per-state rows lo..) from the
        monitor sensor's audit columns (monitor_plugin.c computed them inside the step):
        copies, and V = V_kinetic + V_potential."""
        A, o, hi = self._audit[:nb], self._audit_fields, lo + nb
        assert o is not None
        f = {name: v[lo:hi] for name, v in self.fields.items()}
        for name in AUDIT_SCALARS:
            f[name][:] = A[:, o[name].start]
        f["V"][:] = f["V_kinetic"] + f["V_potential"]
        f["energy_mujoco_kinetic"][:] = self._energy[:nb, 1]
        self._kin_w[lo:hi] = f["V_kinetic"]
        self.W[lo:hi] = A[:, o["W"]].reshape(nb, 2, 6)
        self.F_s[lo:hi] = A[:, o["F_s"]]
        self.tau[lo:hi] = A[:, o["tau"]]
        self.saturated_joint[lo:hi] = A[:, o["saturated_joint"]] != 0.0
        self.speed[lo:hi] = A[:, o["speed"]].reshape(nb, 2, 2)

    def _audit_mismatch(self, lo: int, nb: int) -> np.ndarray:
        """Block rows (indices) whose C audit used another setpoint than the monitor's: the
        law's segment setpoint and path flag in the row against the state's own segment."""
        o = self._audit_fields
        assert o is not None
        A = self._audit[:nb]
        expected = self._flat_setpoints[self.segment[lo : lo + nb]]
        follow = 0.0 if self.references.path is None else 1.0
        bad = np.any(A[:, o["sp"]] != expected, axis=1) | (A[:, o["follow"].start] != follow)
        return np.flatnonzero(bad)

    def _law(self, state: ArmsState, sp: Setpoint) -> np.ndarray:
        if self.controller.vectorised:
            return self.controller.law(state, sp)
        rows = []
        names = ("p_1d", "R_1d", "p_2d", "R_2d", "F_d")
        for b in range(len(state.p)):
            one = ArmsState(*(getattr(state, f)[b] for f in ArmsState.__dataclass_fields__))
            rows.append(self.controller.law(one, Setpoint(*(getattr(sp, n)[b] for n in names))))
        return np.array(rows)

    def _U_against(self, j: int, seg: int) -> float:
        geo = Geometry(p=self.p[j], R=self.R[j], p_G=self.p_G[j], R_G=self.R_G[j])
        return float(potential(self.form, geo, self.references.setpoint_at(self.t[j], seg)))

    def _V_window(self, lo: int, seg: int) -> np.ndarray:
        V = self.fields["V"][lo : lo + 5].copy()
        for j in np.flatnonzero(self.segment[lo : lo + 5] != seg):
            V[j] = self._kin_w[lo + j] + self._U_against(int(lo + j), seg)
        return V

    def _derivatives(self, start: int, stop: int) -> None:
        """dV/dt, dK/dt and the residual for states start..stop-1 (their windows are known).

        Vectorised over the states; only windows that hold states of another setpoint segment
        are re-evaluated one by one (against the audited state's setpoint).
        """
        f, h, last = self.fields, self.h, self._processed - 1
        # In rows of the per-state arrays (the window starts at state `base`).
        base = self.base
        start, stop, last = start - base, stop - base, last - base
        sl = slice(start, stop)
        if last + base < 4:  # fewer than five states in the whole run
            if last >= 1:
                f["dVdt"][: last + 1] = np.gradient(f["V"][: last + 1], h)
                f["dKdt"][: last + 1] = np.gradient(self._kin_w[: last + 1], h)
            self.audited[: last + 1] = False
        else:
            k = np.arange(start, stop)
            first, end = self._intervals(k, last)
            lo = np.minimum(np.maximum(k - 2, first), end - 4)
            inside = lo >= first  # else the hold interval is shorter than four steps
            lo = np.where(inside, lo, np.clip(k - 2, -base, last - 4))  # state 0 = row -base
            window = lo[:, None] + np.arange(5)
            stencil = _STENCILS[k - lo] / (12.0 * h)
            seg = self.segment[k]
            smooth = inside & np.all(self.segment[window] == seg[:, None], axis=1)
            nc = self.n_constraints
            smooth &= np.all(nc[window] == nc[k][:, None], axis=1)
            V = f["V"][window]
            for i in np.flatnonzero(np.any(self.segment[window] != seg[:, None], axis=1)):
                V[i] = self._V_window(int(lo[i]), int(seg[i]))
            f["dVdt"][sl] = np.sum(stencil * V, axis=1)
            f["dKdt"][sl] = np.sum(stencil * self._kin_w[window], axis=1)
            self.audited[sl] = smooth
        f["residual"][sl] = f["dVdt"][sl] - f["dVdt_predicted"][sl] - f["P_known"][sl]

    def _intervals(self, k: np.ndarray, last: int) -> tuple[np.ndarray, np.ndarray]:
        """First and last row of the smooth (hold) interval each row k is audited in.

        Rows, not states: the window starts at state ``base``. An interval begun before the
        window is reported as beginning at row 0 (or state 0): the audited rows are at least
        four past row 0, so where it began before that does not change their stencil.
        """
        if not self.sampled:
            return np.full_like(k, -self.base), np.full_like(k, last)
        # Rows at which a new hold interval's first step ends.
        changes = np.flatnonzero(np.diff(self.hold[: last + 1])) + 1
        i = np.searchsorted(changes, k, side="right")  # intervals begun at or before k
        bounds = np.concatenate([[1 if self.base == 0 else 0], changes, [last + 1]])
        first = bounds[i] - 1
        return np.maximum(first, -self.base), bounds[i + 1] - 1

    def ready(self) -> range:
        """Indices whose rows became final since the last call."""
        if self._finished:
            self._process()
            upto = self._processed
        else:  # a one-sided stencil at the start of an interval reaches four states ahead
            upto = max(self._processed - 4, 0)
        start = self._emitted
        if upto > start:
            self._derivatives(start, upto)
            self._emitted = upto
        return range(start, max(upto, start))

    def finish(self) -> None:
        """No more states are coming (end of run, divergence or interrupt)."""
        self._finished = True

    @property
    def n_observed(self) -> int:
        return self._observed

    def monitor_rows(self, rows: range) -> np.ndarray:
        """/monitor rows of the given states, fields in MONITOR_FIELDS order, (n, 21)."""
        sl = self.local(rows)
        columns = [
            self.audited[sl].astype(float) if name == "audited" else self.fields[name][sl]
            for name, _ in MONITOR_FIELDS
        ]
        return np.stack(columns, axis=1)

    def series(self) -> MonitorSeries:
        """Everything final so far (call after ``finish()`` + ``ready()`` for the whole run).

        Only with ``keep_series=True``: a bounded window does not hold the whole run.
        """
        if not self.keep_series:
            raise RuntimeError(
                "the monitor kept a bounded window only: run with keep_series=True for series()"
            )
        n = self._emitted
        return MonitorSeries(
            t=np.arange(n) * self.h,
            fields={name: v[:n] for name, v in self.fields.items()},
            audited=self.audited[:n],
            speed=self.speed[:n],
            p_tool=self.p[:n],
            saturated=self.saturated[:n],
        )
