"""The verdict's evidence (monitor/evidence.py) accumulated block by block in bounded memory.

`EvidenceStream` is fed by `AuditStatistics` (monitor/statistics.py): every state's row once,
in order (`rows`), and every state again once its dV/dt tolerance is judged (`judged`, up to
four states later: the tolerance needs the stencil's look-ahead). After `finish` it returns
the same records as the whole-array functions of evidence.py. Both paths of `decide` (a whole
series, or a run's blocks) go through it, so their results are bit-identical for any block
split (tests/test_bounded_monitor.py).

What is kept, and why it is small:

* Growth (continuous mode): running sums and extrema only: the cumulative booked energy and
  allowance, the running minimum of V_net with the allowance at it, the largest rise and the
  largest rise beyond its allowance. The round-off floor ``floor_rel * max|V|`` is a constant
  of the run, subtracted at the end (the whole-array form subtracts it per state: the same
  up to one rounding at the boundary). The late rise needs "the last quarter", known in
  advance from the planned number of states.
* Limit cycle: the saturated flag per state of the run's last quarter so far, packed (1 bit
  per state, with a count per block: the late share of an early-ended run is over its actual
  length, and its start only moves forward), and V's extrema over the planned run's last two
  eighths.
* Discrete audit (sampled mode): per-period sums, i.e. n / P values per quantity (V at the
  sample instants, booked, gross, dissipated, ZOH and jump energy), plus the current
  period's rows; the tolerance, which needs max|V| of the whole run, is formed at the end.
* Coverage: counts (the audited states after the last full period are the only ones the
  discrete audit's coverage does not decide).

Not streamed: a run that ends before its planned length (diverged: the verdict and
stability say ``diverged`` whatever the rest; interrupted by Ctrl-C) has no late-quarter
growth (0) and no limit-cycle swing ratio (NaN, not found): its planned last quarter never
came, and keeping V for its actual one would not be bounded.
"""

from __future__ import annotations

import numpy as np

from dualarm_sim.monitor.evidence import DiscreteAudit, Growth, LimitCycle, energy_growth


def _cumsum_from(carry: float, x: np.ndarray) -> np.ndarray:
    """carry + x[0], carry + x[0] + x[1], ...: np.cumsum's sequential order, continued."""
    return np.cumsum(np.concatenate([[carry], x]))[1:]


class EvidenceStream:
    """Growth, limit cycle, discrete audit and coverage of one run, fed in blocks.

    Args:
        h: physics timestep [s]. n_planned: states the run is planned to have (n_steps + 1).
        late: share of the run that counts as its end. floor_rel: growth round-off floor
        [-] of max|V|. period_steps: P of a sampled run, None in continuous mode.
        rel_tol, abs_tol_W, roundoff: the discrete audit's tolerance terms.
    """

    def __init__(
        self,
        *,
        h: float,
        n_planned: int,
        late: float,
        floor_rel: float,
        period_steps: int | None,
        rel_tol: float,
        abs_tol_W: float,
        roundoff: float,
    ) -> None:
        self.h, self.N, self.late, self.floor_rel = h, int(n_planned), late, floor_rel
        self.P = period_steps
        self._rel_tol, self._abs_tol, self._roundoff = rel_tol, abs_tol_W, roundoff
        N = self.N
        self._k_late = min(max(1, int(N * (1 - late))), N - 1) if N >= 2 else N
        e = N // 8
        self._eighths = (N - 2 * e, N - e, N) if e >= 2 else None
        self._swing = [np.inf, -np.inf, np.inf, -np.inf]  # min, max before; min, max last
        self.n_rows = 0  # states fed to `rows`
        # per block: (first state, states, saturated count, np.packbits of the flags)
        self._saturated: list[tuple[int, int, int, np.ndarray]] = []
        self._n_saturated = 0
        self._first_saturated = False  # state 0's flag (it has no step before it)
        self.n_audited = 0
        self._audited_after = 0  # audited states after the last full period's end
        # growth (continuous): judged states so far and running quantities
        self.n_judged = 0
        self._booked_sum = 0.0  # [J] cumsum of booked energy
        self._allow_sum = 0.0  # [J] cumsum of the allowance
        self._min = np.inf  # running minimum of V_net [J]
        self._allow_at_min = 0.0  # the allowance's cumsum at the running minimum's state
        self._rise, self._rise_at = 0.0, 0  # largest V_net - running min, its state
        self._excess, self._excess_at = -np.inf, 0  # largest rise - allowance since the min
        self._min_before_late, self._max_late = np.inf, -np.inf  # of V_net
        # discrete (sampled): per-period sums and the current period's rows
        self._period_rows: dict[str, list[np.ndarray]] = {}
        self._pending: dict[str, np.ndarray] = {}
        self._V_at: list[np.ndarray] = []

    # -- feeding ------------------------------------------------------------------------
    def rows(
        self,
        V: np.ndarray,
        audited: np.ndarray,
        saturated: np.ndarray,
        per_period: dict[str, np.ndarray],
    ) -> None:
        """The next states' rows: V (m,) [J], audited (m,) bool (finite dV/dt), saturated (m,)
        bool, and (sampled mode) the per-state quantities summed per period, (m,) each:
        ``booked`` [W] (predicted + known + setpoint), ``gross`` [W], ``dissipated`` [W],
        ``sampling`` [W], ``jumps`` [W] (setpoint + P_ref), ``booked_J`` [J]."""
        m = len(V)
        k0 = self.n_rows
        flags = np.asarray(saturated, dtype=bool)
        count = int(np.count_nonzero(flags))
        if m:
            self._saturated.append((k0, m, count, np.packbits(flags)))
            if k0 == 0:
                self._first_saturated = bool(flags[0])
        self._n_saturated += count
        # The late share of the run starts at int(n (1 - late)) for its final n >= k0 + m: the
        # flags of states before int((k0 + m) (1 - late)) are never read again.
        floor = int((k0 + m) * (1 - self.late))
        while self._saturated and sum(self._saturated[0][:2]) <= floor:
            self._saturated.pop(0)
        self.n_audited += int(np.count_nonzero(audited))
        if self._eighths is not None:
            a, b, c = self._eighths
            for lo, hi, i in ((a, b, 0), (b, c, 2)):
                part = V[max(lo - k0, 0) : max(min(hi - k0, m), 0)]
                if part.size:
                    self._swing[i] = min(self._swing[i], float(np.min(part)))
                    self._swing[i + 1] = max(self._swing[i + 1], float(np.max(part)))
        if self.P is None:
            self.n_rows += m
            return
        P = self.P
        idx = np.arange(k0, k0 + m)
        self._V_at.append(V[idx % P == 0].copy())
        # states 1.. of each period; period j holds states j P + 1 .. (j + 1) P
        for name, x in per_period.items():
            self._pending[name] = np.concatenate([self._pending.get(name, np.zeros(0)), x])
        start = 1 if k0 == 0 else 0  # state 0 starts no period's sum
        for name in per_period:
            self._pending[name] = self._pending[name][start:] if start else self._pending[name]
        n_pend = len(next(iter(self._pending.values()))) if self._pending else 0
        full = n_pend // P
        if full:
            for name, x in self._pending.items():
                sums = x[: full * P].reshape(full, P).sum(axis=1)
                self._period_rows.setdefault(name, []).append(sums)
                self._pending[name] = x[full * P :]
        # audited states after the last full period's end (the discrete audit covers the rest)
        last_end = ((k0 + m - 1) // P) * P  # state index where the latest full period ends
        tail = np.asarray(audited)[max(last_end + 1 - k0, 0) :]
        if last_end >= k0:  # a period ended in this block: count afresh after it
            self._audited_after = int(np.count_nonzero(tail))
        else:
            self._audited_after += int(np.count_nonzero(tail))
        self.n_rows += m

    def judged(self, V: np.ndarray, booked_J: np.ndarray, allow_J: np.ndarray) -> None:
        """The next judged states (continuous growth): V (m,) [J], booked energy (m,) [J] of
        the step ending at each state, the allowance (m,) [J] (dV/dt tolerance times h)."""
        m = len(V)
        if m == 0:
            return
        k0 = self.n_judged
        V_net = V - _cumsum_from(self._booked_sum, booked_J)
        G = _cumsum_from(self._allow_sum, allow_J)
        running = np.minimum.accumulate(np.concatenate([[self._min], V_net]))[1:]
        rises = V_net - running
        # the allowance's cumsum at the latest state where V_net is its running minimum
        at_new = np.where(V_net == running, np.arange(m), -1)
        last_new = np.maximum.accumulate(at_new)
        G_at_min = np.where(last_new >= 0, G[np.maximum(last_new, 0)], self._allow_at_min)
        d = rises - (G - G_at_min)
        i = int(np.argmax(rises))
        if rises[i] > self._rise:
            self._rise, self._rise_at = float(rises[i]), k0 + i
        j = int(np.argmax(d))
        if d[j] > self._excess:
            self._excess, self._excess_at = float(d[j]), k0 + j
        split = min(max(self._k_late - k0, 0), m)
        if split:
            self._min_before_late = min(self._min_before_late, float(np.min(V_net[:split])))
        if split < m:
            self._max_late = max(self._max_late, float(np.max(V_net[split:])))
        self._booked_sum = float(_cumsum_from(self._booked_sum, booked_J)[-1])
        self._allow_sum = float(G[-1])
        self._min = float(running[-1])
        self._allow_at_min = float(G_at_min[-1])
        self.n_judged += m

    # -- results ------------------------------------------------------------------------
    def saturated_steps(self) -> int:
        """States after the first with a clamped joint."""
        return self._n_saturated - int(self._first_saturated)

    def _saturated_from(self, start: int) -> int:
        """States from ``start`` on with a clamped joint."""
        total = 0
        for k0, m, count, packed in self._saturated:
            if k0 >= start:
                total += count
            elif k0 + m > start:  # the block the tail starts in
                total += int(np.count_nonzero(np.unpackbits(packed, count=m)[start - k0 :]))
        return total

    def limit_cycle(self, *, min_saturated: float, min_decay: float) -> LimitCycle:
        """As evidence.limit_cycle over the whole run (the module docstring: early ends)."""
        n = self.n_rows
        start = max(1, int(n * (1 - self.late)))
        frac = self._saturated_from(start) / (n - start) if n > start else 0.0
        if self._eighths is None or n != self.N:
            return LimitCycle(frac, float("nan"), False)
        lo_b, hi_b, lo_l, hi_l = self._swing
        swing_before = hi_b - lo_b
        decay = (hi_l - lo_l) / swing_before if swing_before > 0 else 0.0
        return LimitCycle(frac, decay, frac >= min_saturated and decay >= min_decay)

    def growth(self, scale_J: float) -> Growth:
        """Continuous mode: as evidence.energy_growth; ``scale_J`` = max|V| of the run [J]."""
        if self.n_judged == 0:
            return Growth(0.0, 0.0, 0.0, None, 0.0, 0.0)
        late_rise = 0.0
        if self.n_judged >= 2 and self.n_judged == self.N:
            late_rise = max(self._max_late - self._min_before_late, 0.0)
        rel = self._rise / scale_J if scale_J > 0 else 0.0
        late_rel = late_rise / scale_J if scale_J > 0 else 0.0
        worst = self._excess - self.floor_rel * scale_J
        return Growth(
            self._rise, scale_J, rel, self._rise_at * self.h if self._rise > 0 else None,
            late_rise, late_rel, worst, self._excess_at * self.h if worst > 0 else None,
        )  # fmt: skip

    def discrete(self, vmax: float) -> tuple[DiscreteAudit, Growth]:
        """Sampled mode: the per-period audit (as evidence.discrete_audit) and the growth of
        V at the sample instants; ``vmax`` = max|V| of the run [J]."""
        assert self.P is not None
        P, h, n = self.P, self.h, self.n_rows
        m = (n - 1) // P if n > 0 else 0

        def sums(name: str) -> np.ndarray:
            parts = self._period_rows.get(name, [])
            return (np.concatenate(parts) if parts else np.zeros(0))[:m]

        V_at = (np.concatenate(self._V_at) if self._V_at else np.zeros(0))[: m + 1]
        dV = V_at[1:] - V_at[:-1]
        booked, gross = sums("booked") * h, sums("gross") * h
        dissipated, sampling = -sums("dissipated") * h, sums("sampling") * h
        jumps = sums("jumps") * h
        tol = self._rel_tol * gross + self._abs_tol * P * h + self._roundoff * vmax
        excess = (dV - jumps) - tol
        residual = dV - booked
        total = float(np.sum(gross))
        residual_rel = float(np.sum(np.abs(residual))) / total if m and total > 0 else np.nan
        inc = excess > 0
        covered = np.zeros(n, dtype=bool)
        covered[: m * P + 1 if m else 0] = True
        disc = DiscreteAudit(
            periods=m, covered=covered, dV_J=dV, tol_J=tol, excess_J=excess,
            dissipated_J=dissipated, sampling_J=sampling, residual_J=residual,
            residual_rel=float(residual_rel), increasing=int(np.count_nonzero(inc)),
            first_increase_s=float(int(np.argmax(inc)) * P * h) if inc.any() else None,
            max_excess_J=float(np.max(excess[inc])) if inc.any() else 0.0,
        )  # fmt: skip
        per_period = np.concatenate([[0.0], sums("booked_J")])
        growth = energy_growth(
            V_at, per_period, np.arange(m + 1) * P * h, late=self.late,
            allow_J=np.concatenate([[0.0], tol]), floor_rel=self.floor_rel,
        )  # fmt: skip
        return disc, growth

    def coverage(self, discrete_periods: int | None) -> float:
        """As evidence.audited_fraction: audited states, or inside an audited period."""
        n = self.n_rows
        if n == 0:
            return 0.0
        if not discrete_periods or self.P is None:
            return self.n_audited / n
        return (discrete_periods * self.P + 1 + self._audited_after) / n
