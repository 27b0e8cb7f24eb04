"""The verdict's whole-run statistics, accumulated block by block in bounded memory.

`AuditStatistics` is fed the monitor's final rows in order, in blocks of any length
(`feed`), and after `finish` holds every statistic `verdict.decide` rests on. The result does
not depend on how the run was cut into blocks: feeding a whole series at once
(what ``decide(series)`` does) and feeding it a block at a time (what the
runner does) give bit-identical statistics. That is what lets a run of any length keep only
bounded windows of its states (energy_monitor.py), the series living in the MCAP.

How each statistic streams (definitions in verdict.py's docstring):

* V0, V_end, V_min, max|V|, max dV/dt, the energy mismatch: running extrema (NaN propagates
  as in numpy's max/min).
* The dV/dt tolerance at step k needs the power scale and |V| over k-4..k+4 (a stencil's
  reach), so the last four states of a block are judged when the next block (or `finish`)
  brings their look-ahead; eight states are carried over.
* The residual's rms: sums of squares over fixed chunks of `CHUNK` consecutive states (by
  state index, not by block), added in order, so the floating-point sum is the same for any
  block split.
* Convergence: the last state whose tool speeds were above the threshold, and the tool
  positions since then (the still stretch: which of them lie within CONVERGED_POSITION of the
  final position is known only once the final position is). They are the one record that
  grows with a run's length, 48 bytes per state while the tools stay still: the first
  `STILL_IN_MEMORY` states of a stretch stay in memory, the rest go to an anonymous temporary
  file (deleted when closed), read back in chunks of that size at `finish`, so memory stays
  flat however long the tools stay still.
* The evidence of monitor/evidence.py (growth, limit cycle, discrete audit, coverage): an
  optional `EvidenceStream` (``evidence``), fed every row and every judged state with its
  allowance (monitor/evidence_stream.py says what it keeps).

Moving targets: the claim is passivity, dV/dt <= P_ref (THEORY section 7), so the dV/dt
tolerance is judged on dV/dt - P_ref (P_ref = 0 at rest, or absent from older series).
"""

from __future__ import annotations

import tempfile
from collections.abc import Mapping
from typing import IO

import numpy as np

from dualarm_sim.monitor.evidence_stream import EvidenceStream

CHUNK = 4096  # [states] partition of the residual sums (fixed: independent of the blocks)
STILL_IN_MEMORY = 65536  # [states] still-stretch positions held in memory (3 MB)
REACH = 4  # [states] a five-point stencil's reach either side
_FIELDS = (
    "V",
    "dVdt",
    "dVdt_predicted",
    "P_known",
    "dKdt",
    "residual",
    "energy_mujoco_kinetic",
    "kinetic_joint_space",
    "energy_mujoco_spring",
    "V_spring",
)
# Fields the evidence needs (zeros where a series lacks them: P_ref of an older series).
_EVIDENCE_FIELDS = (
    "P_setpoint", "P_injected", "P_ref", "P_sampling", "P_joint_damping", "P_follower_damping",
)  # fmt: skip


def _nanmax(a: float, b: float) -> float:
    return float(np.max(np.array([a, b])))


def _nanmin(a: float, b: float) -> float:
    return float(np.min(np.array([a, b])))


def _window_max(x: np.ndarray) -> np.ndarray:
    """max of x over k-REACH..k+REACH (clipped at the ends of x), (n,)."""
    out = x.copy()
    for shift in range(1, REACH + 1):
        out[shift:] = np.maximum(out[shift:], x[:-shift])
        out[:-shift] = np.maximum(out[:-shift], x[shift:])
    return out


class AuditStatistics:
    """Whole-run statistics of one run's audit (see the module docstring).

    Args:
        h: physics timestep [s]; state k is at t = k h.
        tol_rel: the integrator's AUDIT_REL_TOL [-].
        pos_abs_tol: POS_ABS_TOL_W [W]; roundoff: ROUNDOFF [-].
        converged_speed: ([m/s], [rad/s]) tool speed thresholds; converged_position [m].
    """

    def __init__(
        self,
        *,
        h: float,
        tol_rel: float,
        pos_abs_tol: float,
        roundoff: float,
        converged_speed: tuple[float, float],
        converged_position: float,
        evidence: EvidenceStream | None = None,
    ) -> None:
        self.h, self.tol_rel = h, tol_rel
        self.evidence = evidence
        self._pos_abs, self._roundoff = pos_abs_tol, roundoff
        self._speed_tol, self._pos_tol = converged_speed, converged_position
        self.n = 0
        self.V0 = self.V_end = float("nan")
        self.V_min, self.vmax = float("inf"), 0.0
        self.V_max = -float("inf")
        self.max_dVdt = -float("inf")
        self.n_audited = 0
        self.n_positive = 0
        self.first_violation_s: float | None = None
        self.max_excess = -float("inf")  # over audited steps
        self.res_abs_max = self.ref_abs_max = 0.0
        self.energy_err_max = -float("inf")
        self.energy_scale_max = -float("inf")
        self._sums = [0.0, 0.0]  # sum res^2, sum ref^2 over the completed chunks, in order
        self._chunk: list[list[np.ndarray]] = [[], []]  # the current chunk's squares
        self._chunk_fill = 0  # states of the current chunk seen
        # Carried over for the look-ahead: the last states' scale, |V|, dV/dt, audited.
        names = ("scale", "absV", "dVdt", "V", "booked")  # dVdt: net of P_ref
        self._tail = {name: np.empty(0) for name in names}
        self._last_P_ref = 0.0  # [W] P_ref of the last state fed
        self._tail_aud = np.empty(0, dtype=bool)
        self._pending = 0  # states at the end of the tail not yet judged
        self._last_moving = -1  # last state whose tool speeds were above the thresholds
        # Tool positions since then: the latest in memory, (STILL_IN_MEMORY, 2, 3) [m], the
        # earlier ones in a temporary file (float64, in order).
        self._still = np.empty((STILL_IN_MEMORY, 2, 3))
        self._still_fill = 0
        self._spill: IO[bytes] | None = None
        self._spilled = 0  # states in the file
        self._converged: float | None = None
        self._finished = False

    # -- feeding ------------------------------------------------------------------------
    def feed(
        self,
        fields: Mapping[str, np.ndarray],
        audited: np.ndarray,
        speed: np.ndarray,
        p_tool: np.ndarray,
        saturated: np.ndarray | None = None,
    ) -> None:
        """The next states' final rows, in order: monitor fields (m,), ``audited`` (m,) bool,
        tool ``speed`` (m, 2, 2) [m/s, rad/s], tool positions ``p_tool`` (m, 2, 3) [m],
        ``saturated`` (m,) bool, a joint clamped (None: none; for the evidence only)."""
        if self._finished:
            raise RuntimeError("AuditStatistics.feed after finish")
        f = {name: np.asarray(fields[name]) for name in _FIELDS}
        m = len(f["V"])
        if m == 0:
            return
        zeros = np.zeros(m)
        extra = {name: np.asarray(fields.get(name, zeros)) for name in _EVIDENCE_FIELDS}
        V, dVdt = f["V"], f["dVdt"]
        aud = np.asarray(audited, dtype=bool) & np.isfinite(dVdt)
        scale = np.abs(f["dVdt_predicted"]) + np.abs(f["P_known"]) + np.abs(f["dKdt"])
        # [J] energy put in on purpose during the step ending at each state: setpoint jumps,
        # testing injection, and the reference port's work (trapezoid of P_ref over the step)
        P_ref = extra["P_ref"]
        ref_J = np.empty(m)
        ref_J[0] = 0.0 if self.n == 0 else 0.5 * self.h * (P_ref[0] + self._last_P_ref)
        ref_J[1:] = 0.5 * self.h * (P_ref[1:] + P_ref[:-1])
        self._last_P_ref = float(P_ref[-1])
        booked = (extra["P_setpoint"] + extra["P_injected"]) * self.h + ref_J
        if self.evidence is not None:
            sat = np.zeros(m, dtype=bool) if saturated is None else np.asarray(saturated)
            e = extra
            per_period = {
                "booked": f["dVdt_predicted"] + f["P_known"] + e["P_setpoint"],
                "gross": scale,
                "dissipated": f["dVdt_predicted"] + e["P_joint_damping"]
                + e["P_follower_damping"],
                "sampling": e["P_sampling"],
                "jumps": e["P_setpoint"] + P_ref,
                "booked_J": booked,
            }  # fmt: skip
            self.evidence.rows(V, aud, sat, per_period)
        if self.n == 0:
            self.V0 = float(V[0])
        self.V_end = float(V[-1])
        self.V_min = _nanmin(self.V_min, float(np.min(V)))
        self.V_max = _nanmax(self.V_max, float(np.max(V)))
        self.vmax = _nanmax(self.vmax, float(np.max(np.abs(V))))
        err = np.abs(f["energy_mujoco_kinetic"] - f["kinetic_joint_space"]) + np.abs(
            f["energy_mujoco_spring"] - f["V_spring"]
        )
        self.energy_err_max = _nanmax(self.energy_err_max, float(np.max(err)))
        energy = f["kinetic_joint_space"] + f["V_spring"]
        self.energy_scale_max = _nanmax(self.energy_scale_max, float(np.max(energy)))
        if aud.any():
            self.n_audited += int(np.count_nonzero(aud))
            self.max_dVdt = max(self.max_dVdt, float(np.max(dVdt[aud])))
            res, ref = f["residual"][aud], scale[aud]
            self.res_abs_max = _nanmax(self.res_abs_max, float(np.max(np.abs(res))))
            self.ref_abs_max = _nanmax(self.ref_abs_max, float(np.max(np.abs(ref))))
        self._add_squares(np.where(aud, f["residual"], 0.0), np.where(aud, scale, 0.0))
        self._convergence(np.asarray(speed), np.asarray(p_tool))
        # The dV/dt tolerance, judged where the look-ahead is known.
        new = {"scale": scale, "absV": np.abs(V), "dVdt": dVdt - P_ref, "V": V, "booked": booked}
        self._tail = {name: np.concatenate([self._tail[name], new[name]]) for name in new}
        self._tail_aud = np.concatenate([self._tail_aud, aud])
        self._pending += m
        self.n += m
        self._judge(final=False)

    def finish(self) -> None:
        """No more states: judge the last ones (their windows end with the run), find the
        convergence time and close the still stretch's file."""
        if not self._finished:
            self._judge(final=True)
            self._converged = self._convergence_time()
            if self._spill is not None:
                self._spill.close()
                self._spill = None
            self._finished = True

    def _add_squares(self, res: np.ndarray, ref: np.ndarray) -> None:
        """Sums of squares over fixed CHUNK-state chunks (zeros where not audited)."""
        done = 0
        while done < len(res):
            take = min(len(res) - done, CHUNK - self._chunk_fill)
            self._chunk[0].append(res[done : done + take] ** 2)
            self._chunk[1].append(ref[done : done + take] ** 2)
            self._chunk_fill += take
            done += take
            if self._chunk_fill == CHUNK:
                self._close_chunk()

    def _close_chunk(self) -> None:
        for i in (0, 1):
            if self._chunk[i]:
                self._sums[i] += float(np.sum(np.concatenate(self._chunk[i])))
            self._chunk[i] = []
        self._chunk_fill = 0

    def _convergence(self, speed: np.ndarray, p_tool: np.ndarray) -> None:
        v_ok = np.all(speed[:, :, 0] < self._speed_tol[0], axis=1)
        w_ok = np.all(speed[:, :, 1] < self._speed_tol[1], axis=1)
        moving = np.flatnonzero(~(v_ok & w_ok))
        if moving.size:  # a new still stretch starts after the last moving state
            self._last_moving = self.n + int(moving[-1])
            self._still_fill = self._spilled = 0
            if self._spill is not None:
                self._spill.seek(0)
                self._spill.truncate()
            p_tool = p_tool[moving[-1] + 1 :]
        done = 0
        while done < len(p_tool):
            if self._still_fill == STILL_IN_MEMORY:
                if self._spill is None:
                    self._spill = tempfile.TemporaryFile(prefix="dualarm-still-")
                self._spill.write(self._still.tobytes())
                self._spilled += STILL_IN_MEMORY
                self._still_fill = 0
            take = min(len(p_tool) - done, STILL_IN_MEMORY - self._still_fill)
            self._still[self._still_fill : self._still_fill + take] = p_tool[done : done + take]
            self._still_fill += take
            done += take

    def _judge(self, *, final: bool) -> None:
        """Judge the pending states whose +-REACH windows are complete."""
        t = self._tail
        n_tail = len(t["scale"])
        start = n_tail - self._pending  # first pending state, in tail coordinates
        stop = n_tail if final else max(n_tail - REACH, start)
        if stop > start:
            window_scale = _window_max(t["scale"])[start:stop]
            v_local = _window_max(t["absV"])[start:stop]
            aud = self._tail_aud[start:stop]
            tol_pos = (
                self.tol_rel * window_scale + self._pos_abs + self._roundoff * v_local / self.h
            )
            excess = np.where(aud, t["dVdt"][start:stop] - tol_pos, -np.inf)
            positive = excess > 0
            if positive.any():
                if self.first_violation_s is None:
                    k0 = self.n - n_tail + start  # state index of tail row `start`
                    self.first_violation_s = float((k0 + int(np.argmax(positive))) * self.h)
                self.n_positive += int(np.count_nonzero(positive))
            if aud.any():
                self.max_excess = max(self.max_excess, float(np.max(excess[aud])))
            if self.evidence is not None:
                self.evidence.judged(t["V"][start:stop], t["booked"][start:stop], tol_pos * self.h)
            self._pending = n_tail - stop
        keep = max(0, stop - REACH) if not final else n_tail
        self._tail = {name: a[keep:] for name, a in t.items()}
        self._tail_aud = self._tail_aud[keep:]

    # -- results ------------------------------------------------------------------------
    def _rms_sums(self) -> tuple[float, float]:
        if self._chunk_fill:
            self._close_chunk()
        return self._sums[0], self._sums[1]

    @property
    def floor(self) -> float:
        """POS_ABS_TOL_W + ROUNDOFF max|V| / h [W]: below it a power is round-off."""
        return self._pos_abs + self._roundoff * self.vmax / self.h

    @property
    def rel_rms(self) -> float:
        """rms(residual) / rms(scale) over the audited steps (NaN if none)."""
        if not self.n_audited:
            return float("nan")
        res2, ref2 = self._rms_sums()
        rms_res = float(np.sqrt(res2 / self.n_audited))
        return rms_res / max(float(np.sqrt(ref2 / self.n_audited)), self.floor)

    @property
    def rel_max(self) -> float:
        """max|residual| / max(scale) over the audited steps (NaN if none)."""
        if not self.n_audited:
            return float("nan")
        return self.res_abs_max / max(self.ref_abs_max, self.floor)

    @property
    def energy_mismatch(self) -> float:
        """max(|kinetic mismatch| + |spring mismatch|) / max(kinetic + spring, 1 uJ)."""
        if not self.n:
            return float("nan")
        return self.energy_err_max / max(self.energy_scale_max, 1e-6)

    @property
    def converged_at_s(self) -> float | None:
        """First time from which the tools are still and at their final positions (None if
        never; known after `finish`)."""
        if not self._finished:
            raise RuntimeError("converged_at_s is known after finish()")
        return self._converged

    def _convergence_time(self) -> float | None:
        n_still = self._spilled + self._still_fill
        if n_still == 0:
            return None  # the last state moves
        p_final = self._still[self._still_fill - 1].copy()

        def last_far(p: np.ndarray) -> int:
            """Index in p of its last state with a tool CONVERGED_POSITION from its final
            position, or -1."""
            near = np.all(np.linalg.norm(p - p_final, axis=2) < self._pos_tol, axis=1)
            far = np.flatnonzero(~near)
            return int(far[-1]) if far.size else -1

        far = last_far(self._still[: self._still_fill])
        if far >= 0:
            far += self._spilled
        elif self._spill is not None:  # the latest far state is in the file, if any
            self._spill.flush()
            size = STILL_IN_MEMORY * 2 * 3 * 8
            for chunk in range(self._spilled // STILL_IN_MEMORY - 1, -1, -1):
                self._spill.seek(chunk * size)
                p = np.frombuffer(self._spill.read(size), dtype=np.float64).reshape(-1, 2, 3)
                j = last_far(p)
                if j >= 0:
                    far = chunk * STILL_IN_MEMORY + j
                    break
        if far == n_still - 1:
            return None  # the final position itself is not finite
        return float((self._last_moving + 1 + far + 1) * self.h)
