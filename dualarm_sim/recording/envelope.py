"""`Envelope`: a bounded summary of S time series for drawing, kept per time bucket.

A bucket holds ``width`` consecutive rows (states) and, per series, the four points a line
plot of those rows can show at one pixel column (M4: Jugel et al., VLDB 2014): the first and
last value, the minimum and the maximum, with their times. There are at most ``capacity``
buckets; when a run outgrows them, neighbours are merged pairwise and ``width`` doubles, so the
length need not be known in advance and memory does not grow with the run. Drawing the four
points of every bucket draws what the full-resolution line draws at a width of at most
``capacity / 2`` pixel columns: no sample is smoothed away, every extreme stays.

While the run has at most ``capacity`` rows, ``width`` is 1 and every sample is kept as it is
(`points` returns the series itself, bit for bit).

NaN is a gap, not a value: minima and maxima ignore it (``fmin``/``fmax``), ``count`` says how
many values of a bucket are not NaN (a series masked to NaN where it is not to be drawn, e.g.
the residual at unaudited states, is drawn only where it has values). Events (e.g. a setpoint
jump) keep the first time they occur in each bucket.
"""

from __future__ import annotations

import numpy as np

NO_EVENT = np.iinfo(np.int64).max
"""`event_t` of a bucket where the event did not occur."""


class Envelope:
    """Per-bucket first/last/min/max (with times) of S series and first times of E events.

    Args:
        n_series: S, the number of series (columns of the ``values`` given to `add`).
        n_events: E, the number of event flags (columns of ``events``).
        capacity: maximum number of buckets (even, >= 2); arrays are allocated once, shape
            (capacity, S) or (capacity, E).
    """

    def __init__(self, n_series: int, *, n_events: int = 0, capacity: int = 2048) -> None:
        if capacity < 2 or capacity % 2:
            raise ValueError(f"capacity must be an even int >= 2, got {capacity!r}")
        self.capacity = capacity
        self.n_series = n_series
        self.n_events = n_events
        self.width = 1
        """Rows per bucket (a power of two)."""
        self.n_rows = 0
        """Rows added so far."""
        self.n_buckets = 0
        """Buckets in use: ceil(n_rows / width) <= capacity."""
        c, s = capacity, n_series
        self._a: dict[str, np.ndarray] = {
            "t_first": np.zeros(c, np.int64),  # [ns]
            "t_last": np.zeros(c, np.int64),
            "first": np.zeros((c, s)),
            "last": np.zeros((c, s)),
            "vmin": np.zeros((c, s)),
            "vmax": np.zeros((c, s)),
            "tmin": np.zeros((c, s), np.int64),
            "tmax": np.zeros((c, s), np.int64),
            "count": np.zeros((c, s), np.int64),
            "event_t": np.full((c, n_events), NO_EVENT, np.int64),
        }

    @property
    def nbytes(self) -> int:
        """Bytes held by the bucket arrays (fixed at construction)."""
        return sum(a.nbytes for a in self._a.values())

    def add(self, t_ns: np.ndarray, values: np.ndarray, events: np.ndarray | None = None) -> None:
        """Append consecutive rows.

        Args:
            t_ns: shape (n,), int64 times [ns], increasing, after the rows already added.
            values: shape (n, S) float64.
            events: shape (n, E) bool, or None when E = 0.
        """
        n = len(t_ns)
        if n == 0:
            return
        if values.shape != (n, self.n_series):
            raise ValueError(f"values shape {values.shape}, expected {(n, self.n_series)}")
        if events is None:
            events = np.zeros((n, self.n_events), bool)
        r0, r1 = self.n_rows, self.n_rows + n
        while -(-r1 // self.width) > self.capacity:
            self._halve()
        w = self.width
        bucket = (r0 + np.arange(n)) // w
        starts = np.flatnonzero(np.diff(bucket, prepend=bucket[0] - 1))
        seg = _reduce(np.asarray(t_ns, np.int64), values, events, starts)
        b = self.n_buckets
        if r0 % w:  # the first segment continues the last bucket
            last = {k: v[b - 1 : b] for k, v in self._a.items()}
            head = {k: v[:1] for k, v in seg.items()}
            for k, v in _combine(last, head).items():
                self._a[k][b - 1] = v[0]
            seg = {k: v[1:] for k, v in seg.items()}
        k_new = len(seg["t_first"])
        for k, v in seg.items():
            self._a[k][b : b + k_new] = v
        self.n_rows = r1
        self.n_buckets = -(-r1 // w)

    def _halve(self) -> None:
        """Merge buckets pairwise (2i, 2i+1); a lone last bucket is merged with itself."""
        b = self.n_buckets
        left = np.arange(0, b, 2)
        right = left + 1
        alone = right >= b
        right[alone] = left[alone]
        a = self._a
        merged = _combine({k: v[left] for k, v in a.items()}, {k: v[right] for k, v in a.items()})
        if alone.any():  # the lone bucket was added to itself: undo its doubled count
            merged["count"][alone] -= a["count"][left[alone]]
        m = len(left)
        for k, v in merged.items():
            a[k][:m] = v
        self.width *= 2
        self.n_buckets = m

    @property
    def t_first_ns(self) -> int:
        """Time of the first row [ns] (0 if none)."""
        return int(self._a["t_first"][0]) if self.n_buckets else 0

    def _view(self, key: str) -> np.ndarray:
        return self._a[key][: self.n_buckets]

    def points(self, s: int) -> tuple[np.ndarray, np.ndarray]:
        """Series `s` as a line: times [ns] (m,) int64 and values (m,), in time order.

        Width 1: every row (the series itself). Wider: per bucket its first, min, max and last
        point in time order (4 points per bucket)."""
        if self.width == 1:
            return self._view("t_first").copy(), self._view("first")[:, s].copy()
        t = np.stack(
            [self._view("t_first"), self._view("tmin")[:, s], self._view("tmax")[:, s],
             self._view("t_last")], axis=1,
        )  # fmt: skip
        y = np.stack(
            [self._view("first")[:, s], self._view("vmin")[:, s], self._view("vmax")[:, s],
             self._view("last")[:, s]], axis=1,
        )  # fmt: skip
        order = np.argsort(t, axis=1, kind="stable")
        return np.take_along_axis(t, order, 1).ravel(), np.take_along_axis(y, order, 1).ravel()

    def extremes(self, s: int) -> tuple[np.ndarray, np.ndarray]:
        """Series `s` as dots: per bucket with values, its min and its max (one dot when they
        are the same sample), times [ns] (m,) int64 and values (m,), in time order. Width 1:
        exactly the rows where the series is not NaN."""
        has = self._view("count")[:, s] > 0
        tmin, tmax = self._view("tmin")[has, s], self._view("tmax")[has, s]
        vmin, vmax = self._view("vmin")[has, s], self._view("vmax")[has, s]
        two = tmax != tmin
        t = np.concatenate([tmin, tmax[two]])
        y = np.concatenate([vmin, vmax[two]])
        order = np.argsort(t, kind="stable")
        return t[order], y[order]

    def count(self, s: int) -> int:
        """Values of series `s` that are not NaN, over all rows."""
        return int(self._view("count")[:, s].sum())

    def event_times(self, e: int) -> np.ndarray:
        """First time [ns] of event `e` in each bucket where it occurs, (m,) int64; width 1:
        every row where it occurs."""
        t = self._view("event_t")[:, e]
        return t[t != NO_EVENT]

    def last(self, s: int) -> float:
        """The last value of series `s` (NaN if no rows)."""
        return float(self._a["last"][self.n_buckets - 1, s]) if self.n_buckets else float("nan")


def _reduce(
    t: np.ndarray, x: np.ndarray, events: np.ndarray, starts: np.ndarray
) -> dict[str, np.ndarray]:
    """Bucket records of the segments of rows beginning at `starts` (vectorised)."""
    n = len(t)
    ends = np.append(starts[1:], n)
    lengths = ends - starts
    vmin = np.fmin.reduceat(x, starts, axis=0)
    vmax = np.fmax.reduceat(x, starts, axis=0)
    rows = np.arange(n)[:, None]

    def first_at(target: np.ndarray) -> np.ndarray:
        # first row of each segment holding its extreme (ties: the earliest); none (all NaN):
        # the segment's first row
        hit = x == np.repeat(target, lengths, axis=0)
        i = np.minimum.reduceat(np.where(hit, rows, n), starts, axis=0)
        return np.where(i == n, starts[:, None], i)

    ev = np.minimum.reduceat(np.where(events, t[:, None], NO_EVENT), starts, axis=0)
    return {
        "t_first": t[starts],
        "t_last": t[ends - 1],
        "first": x[starts],
        "last": x[ends - 1],
        "vmin": vmin,
        "vmax": vmax,
        "tmin": t[first_at(vmin)],
        "tmax": t[first_at(vmax)],
        "count": np.add.reduceat(~np.isnan(x), starts, axis=0, dtype=np.int64),
        "event_t": ev if events.shape[1] else np.zeros((len(starts), 0), np.int64),
    }


def _combine(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Buckets a[i] followed by b[i], merged into one each (ties of extremes: a's)."""
    take_min = (b["vmin"] < a["vmin"]) | (np.isnan(a["vmin"]) & ~np.isnan(b["vmin"]))
    take_max = (b["vmax"] > a["vmax"]) | (np.isnan(a["vmax"]) & ~np.isnan(b["vmax"]))
    return {
        "t_first": a["t_first"],
        "t_last": b["t_last"],
        "first": a["first"],
        "last": b["last"],
        "vmin": np.where(take_min, b["vmin"], a["vmin"]),
        "vmax": np.where(take_max, b["vmax"], a["vmax"]),
        "tmin": np.where(take_min, b["tmin"], a["tmin"]),
        "tmax": np.where(take_max, b["tmax"], a["tmax"]),
        "count": a["count"] + b["count"],
        "event_t": np.minimum(a["event_t"], b["event_t"]),
    }
