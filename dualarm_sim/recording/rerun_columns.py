"""Rerun ``Scalars`` and ``Transform3D`` columns for `send_columns`, built from numpy blocks.

``rr.Scalars.columns(scalars=...)`` re-derives the descriptor, the partition lengths and the
Arrow conversion on every call (~50 us of Python per call; with ~50 entities per chunk most of
the sink's Python time at 1000-step chunks). The run's layout is fixed, so the component
descriptor is taken once from Rerun's own ``Scalars.columns`` and each chunk of each entity is
one `rr.ComponentColumn` over a float64 Arrow array of the block's values (one contiguous copy)
with cached int32 offsets: the same ``list<double>`` column Rerun builds itself. Body poses
likewise (``Transform3D`` translation and quaternion, float32 as Rerun stores them).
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


class TransformColumns:
    """Builds ``Transform3D`` translation and quaternion columns (float32, as Rerun stores
    them), one transform per row."""

    def __init__(self) -> None:
        columns = rr.Transform3D.columns(translation=np.zeros((1, 3)), quaternion=np.zeros((1, 4)))
        self._parts: list[tuple[Any, pa.DataType, int]] = []  # descriptor, item type, width
        for column in columns:
            item_type = column.as_arrow_array().type.value_type  # fixed_size_list<float>[w]
            self._parts.append((column.component_descriptor(), item_type, item_type.list_size))

    def columns(
        self, translation: np.ndarray, quaternion_xyzw: np.ndarray
    ) -> list[rr.ComponentColumn]:
        """Columns of `translation` (n, 3) [m] and `quaternion_xyzw` (n, 4)."""
        n = len(translation)
        offsets = np.arange(n + 1, dtype=np.int32)
        out = []
        for (descriptor, item_type, width), values in zip(
            self._parts, (translation, quaternion_xyzw), strict=True
        ):
            if values.shape != (n, width):
                raise ValueError(f"{descriptor}: shape {values.shape}, expected {(n, width)}")
            flat = pa.array(np.ascontiguousarray(values, np.float32).ravel())
            items = pa.FixedSizeListArray.from_arrays(flat, type=item_type)
            out.append(rr.ComponentColumn(descriptor, _Values(items), offsets=offsets))
        return out
