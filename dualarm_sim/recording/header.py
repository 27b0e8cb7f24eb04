"""The recording interface between the runner and the sinks: `RunHeader` (declared once) and
`Block` (a batch of consecutive physics steps).

A topic is an ordered tuple of `(field_name, width)` pairs; one step of a topic is a flat
float64 row of `sum(width)` values, the fields concatenated in header order. Field names become
protobuf field names in the MCAP and entity names in Rerun, so they must be identifiers.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Any

import numpy as np

TopicLayout = tuple[tuple[str, int], ...]
"""Ordered `(field_name, width)` pairs of one topic; width = number of float64 values."""

RESERVED_TOPICS: frozenset[str] = frozenset({"/tf", "/scene"})
"""Topics the MCAP sink writes itself (body poses, scene geometry); a header may not use them."""

_TOPIC_RE = re.compile(r"^/[A-Za-z][A-Za-z0-9_]*(/[A-Za-z][A-Za-z0-9_]*)*$")
_FIELD_RE = re.compile(r"^[A-Za-z][A-Za-z0-9_]*$")


def _validate_topics(topics: Any) -> dict[str, TopicLayout]:
    """Check and normalise the topic layouts (lists become tuples); raise ValueError/TypeError."""
    if not isinstance(topics, dict) or not topics:
        raise ValueError("RunHeader.topics must be a non-empty dict {topic: ((field, width), ...)}")
    out: dict[str, TopicLayout] = {}
    for topic, layout in topics.items():
        if not isinstance(topic, str) or not _TOPIC_RE.match(topic):
            raise ValueError(
                f"topic name {topic!r} must look like '/name' or '/a/b' (letters, digits, '_')"
            )
        if topic in RESERVED_TOPICS:
            raise ValueError(f"topic {topic!r} is reserved; reserved: {sorted(RESERVED_TOPICS)}")
        fields: list[tuple[str, int]] = []
        seen: set[str] = set()
        for item in layout:
            name, width = item
            if not isinstance(name, str) or not _FIELD_RE.match(name):
                raise ValueError(f"{topic}: field name {name!r} must be an identifier")
            if name in seen:
                raise ValueError(f"{topic}: duplicate field {name!r}")
            if isinstance(width, bool) or not isinstance(width, int | np.integer) or width < 1:
                raise ValueError(f"{topic}.{name}: width must be an int >= 1, got {width!r}")
            seen.add(name)
            fields.append((name, int(width)))
        if not fields:
            raise ValueError(f"topic {topic!r} has no fields")
        out[topic] = tuple(fields)
    return out


@dataclass(frozen=True)
class RunHeader:
    """Everything a sink needs to know before the first step; validated on construction.

    Attributes:
        run_name: short run identifier, e.g. ``"pp_hold"``.
        metadata: free-form string pairs (``"scenario_toml"``, ``"dualarm_sim_version"``,
            ``"mujoco_version"``, ...), stored verbatim in the MCAP metadata record.
        model_xml: the exact compiled model as MJCF (``spec.to_xml()`` / ``mj_saveLastXML``).
        model_mjb: the same model as MuJoCo binary (``mj_saveModel``); may be empty, in which
            case consumers compile ``model_xml``.
        topics: topic -> ordered ``((field, width), ...)``; row width = sum of widths.
        body_names: MuJoCo names of the bodies whose world poses go to ``/tf``, in the order of
            the ``(n_bodies, 7)`` pose rows.
    """

    run_name: str
    metadata: dict[str, str]
    model_xml: str
    model_mjb: bytes
    topics: dict[str, TopicLayout]
    body_names: tuple[str, ...]

    def __post_init__(self) -> None:
        if not isinstance(self.run_name, str) or not self.run_name:
            raise ValueError("RunHeader.run_name must be a non-empty string")
        if not isinstance(self.metadata, dict) or not all(
            isinstance(k, str) and isinstance(v, str) for k, v in self.metadata.items()
        ):
            raise TypeError("RunHeader.metadata must be dict[str, str]")
        if not isinstance(self.model_xml, str) or "<mujoco" not in self.model_xml:
            raise ValueError("RunHeader.model_xml must be MJCF text (a '<mujoco' document)")
        if not isinstance(self.model_mjb, bytes | bytearray):
            raise TypeError("RunHeader.model_mjb must be bytes (may be empty)")
        topics = _validate_topics(self.topics)
        names = tuple(self.body_names)
        if not all(isinstance(n, str) and n for n in names):
            raise ValueError("RunHeader.body_names must be non-empty strings")
        if len(set(names)) != len(names):
            raise ValueError(f"RunHeader.body_names has duplicates: {names}")
        # Defensive copies: a frozen header must not change under the sinks' feet.
        object.__setattr__(self, "metadata", dict(self.metadata))
        object.__setattr__(self, "model_mjb", bytes(self.model_mjb))
        object.__setattr__(self, "topics", topics)
        object.__setattr__(self, "body_names", names)

    def topic_width(self, topic: str) -> int:
        """Number of float64 values in one row of `topic`."""
        return sum(w for _, w in self._layout(topic))

    def field_slices(self, topic: str) -> dict[str, slice]:
        """Field name -> column slice into a row (or a block's ``(n, width)`` array) of `topic`."""
        out: dict[str, slice] = {}
        start = 0
        for name, width in self._layout(topic):
            out[name] = slice(start, start + width)
            start += width
        return out

    def _layout(self, topic: str) -> TopicLayout:
        try:
            return self.topics[topic]
        except KeyError:
            raise KeyError(f"unknown topic {topic!r}; topics are: {sorted(self.topics)}") from None


@dataclass
class Block:
    """Consecutive physics steps handed from the `Recorder` to every sink.

    Attributes:
        t_ns: shape (n,), int64, simulation time of each step [ns], strictly increasing.
        topics: topic -> shape (n, row_width) float64, fields concatenated in header order.
        tf_t_ns: shape (k,), int64, simulation time of each pose sample [ns].
        tf_pose: shape (k, n_bodies, 7) float64: position [m] xyz, then quaternion w, x, y, z
            (MuJoCo convention), per body in `RunHeader.body_names` order.
    """

    t_ns: np.ndarray
    topics: dict[str, np.ndarray]
    tf_t_ns: np.ndarray
    tf_pose: np.ndarray

    @property
    def n_steps(self) -> int:
        """Number of physics steps in the block."""
        return int(self.t_ns.shape[0])
