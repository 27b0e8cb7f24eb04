"""`ReportData`: what report.png draws, accumulated block by block in bounded memory.

A `Sink` (recorder.py): during a run it is fed the same blocks as the MCAP, so `dualarm run`
draws its report without reading the file back; `from_mcap` streams a file (a killed run's
too) into it, `from_run` converts a decoded `RecordedRun`. Memory does not grow with the run:
the drawn series live in an `Envelope` (fixed number of time buckets, every sample kept while
the run has fewer states than buckets), and what the panels need over the whole run is kept as
running scalars:

* per /monitor line, the finite minimum and maximum over all states and over audited states (the
  power panel's y range), and whether it is ever non-zero ("zero throughout");
* the residual's audit reference ``rms(scale)``, scale = |dVdt_predicted| + |P_known| + |dKdt|
  (monitor/verdict.py), as a running sum of squares over the audited states, the audited
  count, the sum of residual^2, and a histogram of the residual's binary exponents (exact
  counts of samples below a power of two: the panel's "off scale" note);
* whether the wrench the law saw ever differs from the true one (draw it or not).
"""

from __future__ import annotations

import queue
import threading
from pathlib import Path

import numpy as np

from .envelope import Envelope
from .header import Block, RunHeader
from .mcap_read import RecordedRun, stream_run

MONITOR_LINES = (
    "V", "V_kinetic", "dVdt", "dVdt_predicted", "P_joint_damping", "P_saturation",
    "P_follower_damping", "P_injected", "P_sampling", "P_ref", "P_constraint",
)  # fmt: skip
"""/monitor fields kept as lines (those the header has)."""
CONTROL_VECTORS = ("sensor_force", "sensor_torque", "sensor_wrench_seen", "internal_force")
"""/control fields kept column by column (sensor_wrench_seen: its force part, 3 columns)."""
POSE_ERRORS = ("pose_error_leader", "pose_error_follower")
"""/control fields kept as norms: |position error| (first 3) and |rotation error| (3:6)."""
RESIDUAL = "|residual| audited"
"""Key of |residual| at audited states with a finite residual (NaN elsewhere)."""
SCALE_FIELDS = ("dVdt_predicted", "P_known", "dKdt")
EXPONENTS = 2200  # np.frexp exponents of float64 lie in [-1073, 1024]
EXPONENT_OFFSET = 1100


def _finite_extremes(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per column, min and max of the finite values of `x` (n, k) (NaN where none)."""
    lo, hi = np.fmin.reduce(x, axis=0), np.fmax.reduce(x, axis=0)
    if np.isinf(lo).any() or np.isinf(hi).any():  # rare: leave infinities out
        f = np.where(np.isfinite(x), x, np.nan)
        lo, hi = np.fmin.reduce(f, axis=0), np.fmax.reduce(f, axis=0)
    return lo, hi


class ReportData:
    """The report's bounded data (a `Sink`); series are addressed by key, e.g. ``"V"``,
    ``"sensor_force 0"``, ``"pose_error_leader pos"``, `RESIDUAL`.

    Args:
        capacity: time buckets of the envelope (of the order of the figure's pixel width).
        threaded: add blocks on a worker thread (`dualarm run`: off the stepping thread; at
            most `max_pending_blocks` wait, so memory stays bounded); read only after `close`.
        max_pending_blocks: bound of the worker's queue [blocks].
    """

    def __init__(
        self, *, capacity: int = 2048, threaded: bool = False, max_pending_blocks: int = 4
    ) -> None:
        self.capacity = capacity
        self._queue: queue.Queue[Block | None] = queue.Queue(maxsize=max_pending_blocks)
        self._worker: threading.Thread | None = None
        self._error: BaseException | None = None
        self._threaded = threaded
        self.header: RunHeader | None = None
        self.status: str | None = None
        """Close status of the run (None: never closed, e.g. a killed run's file)."""
        self.recovered = False
        """True when read from an incomplete file (a killed run), up to its last full row."""

    # -- Sink ---------------------------------------------------------------------------

    def open(self, header: RunHeader) -> None:
        """Lay out the series the header has (called once, first)."""
        self.header = header
        mon = header.field_slices("/monitor") if "/monitor" in header.topics else {}
        ctl = header.field_slices("/control") if "/control" in header.topics else {}
        keys: list[str] = []
        m_cols: list[int] = []
        for name in MONITOR_LINES:
            if name in mon:
                keys.append(name)
                m_cols.append(mon[name].start)
        c_cols: list[int] = []
        for name in CONTROL_VECTORS:
            if name in ctl:
                sl = ctl[name]
                width = min(sl.stop - sl.start, 3)
                keys += [name] if width == 1 else [f"{name} {i}" for i in range(width)]
                c_cols += list(range(sl.start, sl.start + width))
        self._poses: list[tuple[slice, bool]] = []
        for name in POSE_ERRORS:
            if name in ctl:
                sl = ctl[name]
                rot = sl.stop - sl.start >= 6
                self._poses.append((sl, rot))
                keys += [f"{name} pos"] + ([f"{name} rot"] if rot else [])
        self._m_cols = np.array(m_cols, np.intp)
        self._c_cols = np.array(c_cols, np.intp)
        self._residual = "residual" in mon and "audited" in mon
        if self._residual:
            keys.append(RESIDUAL)
            self._res_col = mon["residual"].start
            self._aud_col = mon["audited"].start
            self._scale_cols = [mon[n].start for n in SCALE_FIELDS if n in mon]
        self._audited_col = mon["audited"].start if "audited" in mon else None
        self._setpoint_col = mon["P_setpoint"].start if "P_setpoint" in mon else None
        self._seen = ctl.get("sensor_wrench_seen") if "sensor_force" in ctl else None
        self._force = ctl.get("sensor_force")
        self.keys = tuple(keys)
        self.index = {k: i for i, k in enumerate(keys)}
        self.envelope = Envelope(
            len(keys), n_events=int(self._setpoint_col is not None), capacity=self.capacity
        )
        m = self._m_cols.size  # the /monitor lines: the first m keys
        self.finite_min = np.full(m, np.nan)
        """Per /monitor line, the minimum of its finite values over all states (NaN: none)."""
        self.finite_max = np.full(m, np.nan)
        self.audited_min = np.full(m, np.nan)
        """Per /monitor line, the minimum of its finite values at audited states (NaN: none)."""
        self.audited_max = np.full(m, np.nan)
        self.any_audited = False
        self.nonzero = np.zeros(m, bool)
        """Per /monitor line, whether any value is non-zero (NaN counts, as in ``np.any``)."""
        self.seen_differs = False
        """Whether sensor_wrench_seen[:3] ever differs from sensor_force (NaN differs)."""
        self.n_audited = 0
        """Audited states with a finite residual."""
        self.sum_scale2 = 0.0  # sum of scale^2 over those states [W^2]
        self.sum_residual2 = 0.0  # [W^2]
        self.exponents = np.zeros(EXPONENTS, np.int64)  # of |residual| there, frexp exponents
        self.n_zero_residual = 0
        self.t_last_ns = 0

    def write_block(self, block: Block) -> None:
        """Add one block's rows (bounded work and memory per block); threaded: queue it."""
        if self._error is not None:
            raise RuntimeError("ReportData worker thread failed") from self._error
        if not self._threaded:
            self._add(block)
            return
        if self._worker is None:
            self._worker = threading.Thread(target=self._run, name="ReportData", daemon=True)
            self._worker.start()
        self._queue.put(block)

    def _run(self) -> None:
        while (block := self._queue.get()) is not None:
            if self._error is None:  # after a failure keep draining: the producer never waits
                try:
                    self._add(block)
                except BaseException as exc:  # re-raised on the caller's thread
                    self._error = exc

    def _add(self, block: Block) -> None:
        n = block.n_steps
        if n == 0:
            return
        mon = block.topics.get("/monitor")
        ctl = block.topics.get("/control")
        parts = []
        if mon is not None and self._m_cols.size:
            parts.append(mon[:, self._m_cols])
        if ctl is not None and self._c_cols.size:
            parts.append(ctl[:, self._c_cols])
        for sl, rot in self._poses:
            e = ctl[:, sl]  # type: ignore[index]
            parts.append(np.linalg.norm(e[:, :3], axis=1)[:, None])
            if rot:
                parts.append(np.linalg.norm(e[:, 3:6], axis=1)[:, None])
        audited = None
        if self._audited_col is not None:
            audited = mon[:, self._audited_col] > 0.5  # type: ignore[index]
        if self._residual:
            res = mon[:, self._res_col]  # type: ignore[index]
            ok = audited & np.isfinite(res)
            abs_res = np.abs(res)
            parts.append(np.where(ok, abs_res, np.nan)[:, None])
            self._residual_sums(mon, ok, abs_res[ok])  # type: ignore[arg-type]
        x = np.concatenate(parts, axis=1) if parts else np.zeros((n, 0))
        events = None
        if self._setpoint_col is not None:
            events = (mon[:, self._setpoint_col] != 0)[:, None]  # type: ignore[index]
        self.envelope.add(block.t_ns, x, events)
        lines = x[:, : self._m_cols.size]
        lo, hi = _finite_extremes(lines)
        self.finite_min = np.fmin(self.finite_min, lo)
        self.finite_max = np.fmax(self.finite_max, hi)
        if audited is not None and audited.any():
            self.any_audited = True
            lo, hi = _finite_extremes(lines[audited])
            self.audited_min = np.fmin(self.audited_min, lo)
            self.audited_max = np.fmax(self.audited_max, hi)
        self.nonzero |= np.any(lines != 0, axis=0)
        if self._seen is not None and self._force is not None and not self.seen_differs:
            seen = ctl[:, self._seen.start : self._seen.start + 3]  # type: ignore[index]
            self.seen_differs = bool(np.any(seen != ctl[:, self._force]))  # type: ignore[index]
        self.t_last_ns = int(block.t_ns[-1])

    def _residual_sums(self, mon: np.ndarray, ok: np.ndarray, abs_res: np.ndarray) -> None:
        scale = np.zeros(int(ok.sum()))
        for col in self._scale_cols:
            scale += np.abs(mon[ok, col])
        self.n_audited += int(ok.sum())
        self.sum_scale2 += float(np.sum(scale**2))
        self.sum_residual2 += float(np.sum(abs_res**2))
        zero = abs_res == 0
        self.n_zero_residual += int(zero.sum())
        _, e = np.frexp(abs_res[~zero])  # |r| in [2^(e-1), 2^e)
        self.exponents += np.bincount(e + EXPONENT_OFFSET, minlength=EXPONENTS)

    def close(self, status: str) -> None:
        """Record the run's close status (threaded: after the queued blocks are added)."""
        if self._worker is not None:
            self._queue.put(None)
            self._worker.join()
            self._worker = None
        self.status = status
        if self._error is not None:
            raise RuntimeError("ReportData worker thread failed") from self._error

    # -- what the panels read --------------------------------------------------------------

    @property
    def n_steps(self) -> int:
        """Recorded rows (states t_0 .. t_N: one more than the physics steps)."""
        return self.envelope.n_rows if self.header is not None else 0

    @property
    def sim_time_s(self) -> float:
        """Simulation time of the last recorded state [s] (0 if none)."""
        return self.t_last_ns * 1e-9 if self.n_steps else 0.0

    def t_range_s(self) -> tuple[float, float]:
        """Times of the first and the last recorded state [s] ((0, 0) if none)."""
        if not self.n_steps:
            return 0.0, 0.0
        return float(self.envelope.t_first_ns) * 1e-9, self.t_last_ns * 1e-9

    def has(self, key: str) -> bool:
        """Whether series `key` is kept (the header has its field)."""
        return key in self.index

    def line(self, key: str) -> tuple[np.ndarray, np.ndarray]:
        """Series `key` as a line: times [s] (m,) and values (m,) (`Envelope.points`)."""
        t, y = self.envelope.points(self.index[key])
        return t * 1e-9, y

    def last(self, key: str) -> float:
        """The series' value at the last recorded state."""
        return self.envelope.last(self.index[key])

    def audit_reference(self) -> float:
        """rms(scale) over the audited states [W] (0 when none)."""
        return float(np.sqrt(self.sum_scale2 / self.n_audited)) if self.n_audited else 0.0

    def residual_dots(self) -> tuple[np.ndarray, np.ndarray]:
        """|residual| at audited states as dots: times [s] and values [W] (every audited
        state while the envelope is at width 1, else each bucket's min and max)."""
        t, y = self.envelope.extremes(self.index[RESIDUAL])
        return t * 1e-9, y

    def residuals_below(self, power_of_two_exponent: int) -> int:
        """Audited |residual| values < 2**k (exact, from the exponent histogram)."""
        k = power_of_two_exponent + EXPONENT_OFFSET
        return self.n_zero_residual + int(self.exponents[: max(min(k + 1, EXPONENTS), 0)].sum())

    def setpoint_jumps_s(self) -> np.ndarray:
        """Times [s] of states with P_setpoint != 0 (the first per bucket when wider than 1)."""
        if self._setpoint_col is None:
            return np.zeros(0)
        return self.envelope.event_times(0) * 1e-9

    # -- constructors ----------------------------------------------------------------------

    @classmethod
    def from_run(cls, run: RecordedRun, *, capacity: int = 2048) -> ReportData:
        """The report data of a decoded run (its rows as one block)."""
        data = cls(capacity=capacity)
        data.open(run.header)
        data._add(Block(run.t_ns, run.topics, run.tf_t_ns, run.tf_pose))
        data.status, data.recovered = run.status, run.recovered
        return data

    @classmethod
    def from_mcap(
        cls, path: str | Path, *, capacity: int = 2048, block_rows: int = 4096
    ) -> ReportData:
        """Stream a run's MCAP (complete or a killed run's) into report data, `block_rows`
        rows at a time (memory bounded in the file's length)."""
        data = cls(capacity=capacity)
        data.recovered, data.status = stream_run(path, data, block_rows=block_rows)
        return data
