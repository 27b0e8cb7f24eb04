"""``Scalars`` columns for `rr.RecordingStream.send_columns`, built straight from numpy blocks.

``rr.Scalars.columns(scalars=...)`` re-derives the descriptor, the partition lengths and the
Arrow conversion on every call (~50 us of Python per call; with ~50 entities per chunk most of
the sink's Python time at 1000-step chunks). The run's layout is fixed, so the component
descriptor is taken once from Rerun's own ``Scalars.columns`` and each chunk of each entity is
one `rr.ComponentColumn` over a float64 Arrow array of the block's values (one contiguous copy)
with cached int32 offsets: the same ``list<double>`` column Rerun builds itself.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pyarrow as pa
import rerun as rr


class _Values:
    """A ready Arrow array as a `rr.ComponentBatchLike` (what `rr.ComponentColumn` wraps)."""

    def __init__(self, array: pa.Array) -> None:
        self._array = array

    def as_arrow_array(self) -> pa.Array:
        return self._array


class ScalarColumns:
    """Builds ``Scalars:scalars`` columns: a (n, k) float64 block is n rows of k scalars."""

    def __init__(self) -> None:
        (column,) = rr.Scalars.columns(scalars=np.zeros(1))
        self._descriptor: Any = column.component_descriptor()
        self._offsets: dict[tuple[int, int], np.ndarray] = {}  # (n, k) -> int32 offsets

    def column(self, values: np.ndarray) -> rr.ComponentColumn:
        """The column of `values`, shape (n, k) float64 (copied once, contiguously)."""
        n, k = values.shape
        offsets = self._offsets.get((n, k))
        if offsets is None:
            offsets = np.arange(0, (n + 1) * k, k, dtype=np.int32)
            if len(self._offsets) > 16:  # a run has ~2 chunk lengths; stay bounded anyway
                self._offsets.clear()
            self._offsets[(n, k)] = offsets
        flat = pa.array(np.ascontiguousarray(values, np.float64).ravel())
        return rr.ComponentColumn(self._descriptor, _Values(flat), offsets=offsets)
