"""`Recorder`: the per-step block buffer between the runner and the sinks.

The hot path is a copy into preallocated numpy buffers: `append_block` copies a run of
consecutive steps (one slice per topic, what the runner hands over), `append` one row. Every
`block_steps` steps the filled buffers become a `Block`, are handed to each sink's
`write_block`, and fresh buffers are allocated (a sink may keep the block, e.g. to send it from
a worker thread). Body poses are appended at the decimated rate `tf_rate_hz`; the runner asks
`pose_due(t_ns)` each step (or `poses_due` once for a block of steps) and calls `append_pose`
when it says so.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from types import TracebackType
from typing import Protocol, Self, runtime_checkable

import numpy as np

from .header import Block, RunHeader


@runtime_checkable
class Sink(Protocol):
    """What the `Recorder` drives. Sinks must not block the physics on a viewer."""

    def open(self, header: RunHeader) -> None:
        """Prepare outputs for the run described by `header` (called once, first)."""

    def write_block(self, block: Block) -> None:
        """Consume one block; the sink may keep references to its arrays."""

    def close(self, status: str) -> None:
        """Finish outputs; `status` is e.g. ``"ok"`` or ``"error: ..."``. Called once, last."""


class Recorder:
    """Buffers per-step rows in blocks and hands full blocks to the sinks.

    Args:
        header: the run's layout; sinks are opened with it at construction.
        sinks: objects implementing `Sink`.
        block_steps: steps per block (default 1000: 1 s at 1 kHz). A block is also the unit of
            loss after a crash (the MCAP sink flushes after every block).
        tf_rate_hz: body-pose sample rate [Hz]; 0 disables poses.
        timestep: physics timestep [s]; sizes the pose buffer of a block.
    """

    def __init__(
        self,
        header: RunHeader,
        sinks: Sequence[Sink],
        *,
        block_steps: int = 1000,
        tf_rate_hz: float = 100.0,
        timestep: float,
    ) -> None:
        if not isinstance(header, RunHeader):
            raise TypeError(f"header must be a RunHeader, got {type(header).__name__}")
        if isinstance(block_steps, bool) or not isinstance(block_steps, int) or block_steps < 1:
            raise ValueError(f"block_steps must be an int >= 1, got {block_steps!r}")
        if not (math.isfinite(tf_rate_hz) and tf_rate_hz >= 0.0):
            raise ValueError(f"tf_rate_hz must be finite and >= 0, got {tf_rate_hz!r}")
        if not (math.isfinite(timestep) and timestep > 0.0):
            raise ValueError(f"timestep must be finite and > 0 [s], got {timestep!r}")
        self.header = header
        self.block_steps = block_steps
        self.tf_rate_hz = float(tf_rate_hz)
        self.timestep = float(timestep)
        self._sinks = list(sinks)
        self._widths = {t: header.topic_width(t) for t in header.topics}
        self._n_bodies = len(header.body_names)
        # Poses per block at the nominal rate, plus slack for rounding of the sample grid.
        nominal = math.ceil(block_steps * timestep * tf_rate_hz) if tf_rate_hz > 0 else 0
        self._tf_capacity = min(block_steps, nominal) + 2
        self._tf_period_ns = round(1e9 / tf_rate_hz) if tf_rate_hz > 0 else 0
        self._next_pose_ns = -(2**63) if tf_rate_hz > 0 else 2**63 - 1
        self._last_t_ns = -(2**63)
        self._n = 0
        self._k = 0
        self.n_steps = 0
        """Steps appended so far (all blocks)."""
        self.n_blocks = 0
        """Blocks handed to the sinks so far."""
        self._closed = False
        self._allocate()
        opened: list[Sink] = []
        try:
            for sink in self._sinks:
                sink.open(header)
                opened.append(sink)
        except BaseException:
            for sink in reversed(opened):
                try:
                    sink.close("error: another sink failed to open")
                except Exception:  # the open error is the one to report
                    pass
            raise

    def _allocate(self) -> None:
        n = self.block_steps
        self._t = np.empty(n, np.int64)
        self._bufs = {t: np.empty((n, w), np.float64) for t, w in self._widths.items()}
        self._buf_items = tuple(
            (t, b, (w,))
            for (t, b), w in zip(self._bufs.items(), self._widths.values(), strict=True)
        )
        self._tf_t = np.empty(self._tf_capacity, np.int64)
        self._tf_pose = np.empty((self._tf_capacity, self._n_bodies, 7), np.float64)

    def append(self, t_ns: int, rows: Mapping[str, np.ndarray]) -> None:
        """Record one physics step.

        Args:
            t_ns: simulation time [ns], strictly increasing across calls.
            rows: topic -> flat float64 row of shape (row_width,), one entry per header topic.
        """
        if t_ns <= self._last_t_ns:
            raise ValueError(f"t_ns must increase: {t_ns} after {self._last_t_ns}")
        if len(rows) != len(self._buf_items):
            raise KeyError(f"rows has topics {sorted(rows)}; expected {sorted(self._bufs)}")
        i = self._n
        for topic, buf, shape in self._buf_items:
            row = rows[topic]
            if row.shape != shape:
                raise ValueError(f"{topic}: row shape {row.shape}, expected {shape}")
            buf[i] = row
        self._t[i] = t_ns
        self._last_t_ns = t_ns
        self._n = i + 1
        if self._n == self.block_steps:
            self._emit()

    def append_block(self, t_ns: np.ndarray, rows: Mapping[str, np.ndarray]) -> None:
        """Record consecutive physics steps at once; the blocks handed to the sinks are the
        same as from one `append` per step.

        Args:
            t_ns: simulation times [ns], (n,) int64, strictly increasing (and after the last
                step recorded).
            rows: topic -> (n, row_width) float64, one entry per header topic.
        """
        t_ns = np.asarray(t_ns, dtype=np.int64)
        n = len(t_ns)
        if n == 0:
            return
        if t_ns.ndim != 1:
            raise ValueError(f"t_ns must be 1-D, got shape {t_ns.shape}")
        if int(t_ns[0]) <= self._last_t_ns or np.any(np.diff(t_ns) <= 0):
            raise ValueError(f"t_ns must increase (first {int(t_ns[0])} after {self._last_t_ns})")
        if len(rows) != len(self._buf_items):
            raise KeyError(f"rows has topics {sorted(rows)}; expected {sorted(self._bufs)}")
        for topic, _, shape in self._buf_items:
            if rows[topic].shape != (n, *shape):
                raise ValueError(f"{topic}: shape {rows[topic].shape}, expected {(n, *shape)}")
        done = 0
        while done < n:
            i = self._n
            take = min(n - done, self.block_steps - i)
            for topic, buf, _ in self._buf_items:
                buf[i : i + take] = rows[topic][done : done + take]
            self._t[i : i + take] = t_ns[done : done + take]
            self._n = i + take
            done += take
            self._last_t_ns = int(t_ns[done - 1])
            if self._n == self.block_steps:
                self._emit()

    def pose_due(self, t_ns: int) -> bool:
        """True when a body-pose sample is due at simulation time `t_ns` [ns]."""
        return t_ns >= self._next_pose_ns

    def poses_due(self, t_ns: np.ndarray) -> np.ndarray:
        """Indices into the increasing times ``t_ns`` (n,) [ns] at which `pose_due` says True
        when each due sample is appended in turn (no Python per time): the first at or after
        the next pose time, then the first of every later pose period."""
        t_ns = np.asarray(t_ns, dtype=np.int64)
        if not self._tf_period_ns or not len(t_ns) or t_ns[-1] < self._next_pose_ns:
            return np.zeros(0, dtype=np.intp)
        i0 = int(np.argmax(t_ns >= self._next_pose_ns))
        period = t_ns[i0:] // self._tf_period_ns
        return i0 + np.flatnonzero(np.concatenate([[True], period[1:] != period[:-1]]))

    def append_pose(self, t_ns: int, pose: np.ndarray) -> None:
        """Record the world poses of the header's bodies at `t_ns` [ns].

        Args:
            t_ns: simulation time [ns].
            pose: shape (n_bodies, 7): position [m] xyz, quaternion wxyz, per `body_names`.
        """
        if pose.shape != (self._n_bodies, 7):
            raise ValueError(f"pose shape {pose.shape}, expected {(self._n_bodies, 7)}")
        if self._k == len(self._tf_t):
            # Poses lead the rows by the producer's lag (the runner's monitor hands rows over
            # a monitor block late): grow this block's pose buffer rather than cut the block
            # short, so blocks do not depend on how the rows were handed over.
            self._tf_t = np.concatenate([self._tf_t, np.empty_like(self._tf_t)])
            self._tf_pose = np.concatenate([self._tf_pose, np.empty_like(self._tf_pose)])
        self._tf_t[self._k] = t_ns
        self._tf_pose[self._k] = pose
        self._k += 1
        if self._tf_period_ns:
            self._next_pose_ns = (t_ns // self._tf_period_ns + 1) * self._tf_period_ns

    def _emit(self) -> None:
        n, k = self._n, self._k
        if n == 0 and k == 0:
            return
        block = Block(
            t_ns=self._t[:n],
            topics={t: b[:n] for t, b in self._bufs.items()},
            tf_t_ns=self._tf_t[:k],
            tf_pose=self._tf_pose[:k],
        )
        self._allocate()
        self._n = self._k = 0
        self.n_steps += n
        self.n_blocks += 1
        for sink in self._sinks:
            sink.write_block(block)

    def close(self, status: str = "ok") -> None:
        """Flush the partial block and close every sink (idempotent)."""
        if self._closed:
            return
        self._closed = True
        errors: list[BaseException] = []
        try:
            self._emit()
        except Exception as exc:
            errors.append(exc)
            status = f"error: {exc!r}" if status == "ok" else status
        for sink in self._sinks:
            try:
                sink.close(status)
            except Exception as exc:
                errors.append(exc)
        if errors:
            raise errors[0]

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close(
            "ok" if exc is None else f"error: {exc_type.__name__ if exc_type else ''}: {exc}"
        )
