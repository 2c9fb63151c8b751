"""ROS 2 messages as DDS sees them: names, layout and bytes as rmw_cyclonedds_cpp has them.

A ROS 2 topic ``/odometry/filtered`` of type ``nav_msgs/msg/Odometry`` is, on the wire, the
DDS topic ``rt/odometry/filtered`` of type ``nav_msgs::msg::dds_::Odometry_`` (rosidl's IDL
puts each message in a ``dds_`` module with a trailing underscore). The structs are final
and key-less, and the payload is plain CDR (XCDR1, little-endian, with the 4-byte
encapsulation header): the bytes a ROS 2 bag stores, which rosbags reads and writes.

The DDS types are built from rosbags' ROS 2 type store (graphloc.sources.msgtypes), the
message definitions graphloc reads bags with, so every message graphloc uses has its DDS
type without hand-written IDL. The Cyclone DDS binding derives the XTypes type information
from them, which is what ``cyclonedds typeof`` shows. Every field has its ROS default (0,
"", a zero array, an empty sequence), so ``dds_type("nav_msgs/msg/Odometry")()`` builds as
rclpy's ``Odometry()`` does, and graphloc.ros.convert fills it as it fills a rospy message.

Incoming messages are not decoded with these classes: the node hands the CDR bytes to
rosbags (``deserialize``), ~3.5x faster than the binding's pure-Python decoder (35 vs
120 us per Odometry), and the very converters the offline reader uses then read them.
"""

from __future__ import annotations

import dataclasses
from functools import cache
from typing import Any

from cyclonedds.idl import IdlMeta, IdlStruct
from cyclonedds.idl import types as _idl_types
from rosbags.typesys.store import Nodetype

from graphloc.sources.msgtypes import typestore

# Cyclone's IDL types are subscripted at run time (array[T, n]); to a type checker they are
# plain classes, so the module is typed loosely here.
idl: Any = _idl_types

# rosidl's mapping of ROS 2 primitive types to IDL (char is uint8 in ROS 2, byte an octet).
_PRIMITIVES: dict[str, Any] = {
    "bool": bool, "byte": idl.byte, "char": idl.uint8, "int8": idl.int8, "uint8": idl.uint8,
    "int16": idl.int16, "uint16": idl.uint16, "int32": idl.int32, "uint32": idl.uint32,
    "int64": idl.int64, "uint64": idl.uint64, "float32": idl.float32,
    "float64": idl.float64, "string": str,
}


def dds_type_name(ros_type: str) -> str:
    """'nav_msgs/msg/Odometry' -> 'nav_msgs::msg::dds_::Odometry_'."""
    pkg, kind, name = ros_type.split("/")
    return f"{pkg}::{kind}::dds_::{name}_"


def ros_type_name(dds_name: str) -> str:
    """'nav_msgs::msg::dds_::Odometry_' -> 'nav_msgs/msg/Odometry' (other names as they are:
    a type that did not come from ROS 2)."""
    parts = dds_name.split("::")
    if len(parts) == 4 and parts[2] == "dds_" and parts[3].endswith("_"):
        return f"{parts[0]}/{parts[1]}/{parts[3][:-1]}"
    return dds_name


def dds_topic_name(topic: str) -> str:
    """An absolute ROS topic name as rmw names its DDS topic: '/tf' -> 'rt/tf'."""
    return "rt/" + topic.lstrip("/")


def type_hash_user_data(ros_type: str) -> bytes:
    """What rmw (Iron and later) puts in each endpoint's USER_DATA QoS, so that
    ``ros2 topic info -v`` shows the type hash; Humble ignores it."""
    return f"typehash={typestore(2).hash_rihs01(ros_type)};".encode()


@cache
def dds_type(ros_type: str) -> Any:
    """The Cyclone DDS type of a ROS 2 message (nested types built and cached too).

    Built at run time from the message definition, so typed ``Any``: its fields are known
    only then."""
    _, fields = typestore(2).fielddefs[ros_type]
    name = ros_type.split("/")[-1] + "_"
    namespace: Any = IdlMeta.__prepare__(name, (IdlStruct,), typename=dds_type_name(ros_type))
    for fname, (node, desc) in fields:
        ftype, default = _field(node, desc)
        namespace["__annotations__"][fname] = ftype
        namespace[fname] = default
    return dataclasses.dataclass(IdlMeta(name, (IdlStruct,), namespace))


def _field(node: Nodetype, desc: Any) -> tuple[Any, Any]:
    """(IDL type, dataclass default) of one field of a rosbags message definition."""
    if node == Nodetype.BASE:
        base, bound = desc
        ftype = idl.bounded_str[bound] if base == "string" and bound else _PRIMITIVES[base]
        zero = "" if base == "string" else False if base == "bool" else 0.0 if \
            base.startswith("float") else 0
        return ftype, zero
    if node == Nodetype.NAME:
        nested = dds_type(desc)
        return nested, dataclasses.field(default_factory=nested)
    (inner_node, inner_desc), length = desc
    inner, zero = _field(inner_node, inner_desc)
    if node == Nodetype.ARRAY:
        if isinstance(zero, dataclasses.Field):  # an array of messages: one default each
            make: Any = zero.default_factory
            return idl.array[inner, length], dataclasses.field(
                default_factory=lambda: [make() for _ in range(length)])
        return idl.array[inner, length], dataclasses.field(default_factory=lambda: [zero] * length)
    seq = idl.sequence[inner, length] if length else idl.sequence[inner]
    return seq, dataclasses.field(default_factory=list)


def deserialize(raw: bytes, ros_type: str) -> Any:
    """CDR bytes of a ROS 2 message (with the encapsulation header) as rosbags' message."""
    return typestore(2).deserialize_cdr(raw, ros_type)
