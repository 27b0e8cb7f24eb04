"""Protobuf schemas generated from a topic layout, and dynamic message classes from stored
schemas.

A topic ``/monitor`` with layout ``(("V", 1), ("sensor_force", 3))`` becomes

    syntax = "proto3";
    package dualarm_sim;
    message Monitor { double V = 1; repeated double sensor_force = 2; }   // packed

so that Foxglove plots address ``/monitor.V`` and ``/monitor.sensor_force[0]``. Field numbers
follow layout order starting at 1. The MCAP stores each schema as a serialized
``FileDescriptorSet`` (the ``protobuf`` schema encoding of the MCAP well-known profile).
"""

from __future__ import annotations

import re
from typing import Any

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

from .header import TopicLayout

PACKAGE = "dualarm_sim"
"""Protobuf package of the per-step topic messages."""


def message_name_from_topic(topic: str) -> str:
    """``/monitor`` -> ``Monitor``, ``/arm/left_state`` -> ``ArmLeftState``."""
    parts = [p for p in re.split(r"[^A-Za-z0-9]+", topic) if p]
    if not parts:
        raise ValueError(f"cannot derive a message name from topic {topic!r}")
    return "".join(p[0].upper() + p[1:] for p in parts)


def schema_name_from_topic(topic: str) -> str:
    """Fully qualified protobuf message name of a topic, e.g. ``dualarm_sim.Monitor``."""
    return f"{PACKAGE}.{message_name_from_topic(topic)}"


def file_descriptor_set_from_layout(topic: str, layout: TopicLayout) -> bytes:
    """Serialized ``FileDescriptorSet`` with one message for `topic`'s layout.

    Width-1 fields are ``double``; wider fields are ``repeated double`` (packed in proto3).
    """
    name = message_name_from_topic(topic)
    fdp = descriptor_pb2.FileDescriptorProto(
        name=f"{PACKAGE}/{name}.proto", package=PACKAGE, syntax="proto3"
    )
    msg = fdp.message_type.add(name=name)
    label_optional = descriptor_pb2.FieldDescriptorProto.LABEL_OPTIONAL
    label_repeated = descriptor_pb2.FieldDescriptorProto.LABEL_REPEATED
    for number, (field_name, width) in enumerate(layout, start=1):
        msg.field.add(
            name=field_name,
            number=number,
            type=descriptor_pb2.FieldDescriptorProto.TYPE_DOUBLE,
            label=label_optional if width == 1 else label_repeated,
            json_name=field_name,
        )
    return descriptor_pb2.FileDescriptorSet(file=[fdp]).SerializeToString()


def message_class_from_schema(schema_name: str, schema_data: bytes) -> type[Any]:
    """Dynamic protobuf message class for `schema_name` from a serialized FileDescriptorSet
    (as stored in an MCAP schema record, e.g. ``foxglove.FrameTransforms``)."""
    fds = descriptor_pb2.FileDescriptorSet.FromString(schema_data)
    pool = descriptor_pool.DescriptorPool()
    pending = list(fds.file)
    added: set[str] = set()
    while pending:  # add files after their dependencies
        progressed = False
        for fdp in list(pending):
            if all(dep in added for dep in fdp.dependency):
                pool.Add(fdp)
                added.add(fdp.name)
                pending.remove(fdp)
                progressed = True
        if not progressed:
            missing = {d for f in pending for d in f.dependency if d not in added}
            raise ValueError(f"schema {schema_name}: unresolved proto dependencies {missing}")
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema_name))
