"""Block <-> protobuf bytes, and which topic each block goes to.

The conversion is generic: a block's dataclass fields map by name onto the fields of
the message of the same name in :data:`crankpress.acquire.schema.MESSAGES`.
Arrays travel as raw little-endian bytes (``np.frombuffer`` on the way back), so a round
trip is bit-exact and costs next to nothing at test-bed data rates.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from . import blocks as B
from .schema import CLASSES, MESSAGES

#: Message name -> block dataclass.
BLOCK_CLASSES = {cls.__name__: cls for cls in B.BLOCK_TYPES}
BLOCK_CLASSES["AnalogChannel"] = B.AnalogChannel

_FIXED_TOPICS = {
    "AnalogBlock": "/raw/adc",
    "Setpoint": "/testbed/setpoint",
    "TruthKinematics": "/truth/kinematics",
    "TruthPressure": "/truth/pressure",
    "TruthCycle": "/truth/cycles",
    "TruthEncoder": "/truth/encoder",
    "Marker": "/events",
    "Kinematics": "/derived/kinematics",
    "CylinderPressure": "/derived/pressure",
    "MergedPressure": "/derived/merged",
    "CycleMetrics": "/derived/cycles",
}

#: Topic prefixes. Raw topics hold data as acquired; truth only exists in simulations.
RAW_PREFIX, TRUTH_PREFIX, DERIVED_PREFIX = "/raw/", "/truth/", "/derived/"


class CodecError(ValueError):
    """A message cannot be decoded into a block (wrong dtype, unknown schema ...)."""


def topic_for(block) -> str:
    """The MCAP topic a block is recorded on."""
    name = type(block).__name__
    if name == "CounterBlock":
        return f"/raw/encoder/{block.channel}"
    if name == "ToothBlock":
        return f"/raw/teeth/{block.channel}"
    if name == "CanFrameBlock":
        return f"/raw/can/{block.channel}"
    try:
        return _FIXED_TOPICS[name]
    except KeyError:
        raise CodecError(f"no topic for block type {name}") from None


def message_name(block) -> str:
    """Name of the protobuf message of a block."""
    name = type(block).__name__
    if name not in MESSAGES:
        raise CodecError(f"block type {name} has no schema")
    return name


def _fill(msg, name: str, obj) -> None:
    for field_name, kind in MESSAGES[name]:
        value = getattr(obj, field_name)
        if kind.startswith("array:"):
            dtype = np.dtype(kind[6:])
            arr = np.asarray(value)
            if arr.dtype != dtype:
                if arr.size:  # never convert raw data silently
                    raise CodecError(
                        f"{name}.{field_name}: expected dtype {dtype.str}, got {arr.dtype.str}"
                    )
                arr = arr.astype(dtype)
            arr = np.ascontiguousarray(arr)
            sub = getattr(msg, field_name)
            sub.dtype = dtype.str
            sub.shape.extend(arr.shape)
            sub.data = arr.tobytes()
        elif kind.startswith("repeated:"):
            sub_name = kind[9:]
            items = value.items() if isinstance(value, dict) else value
            for item in items:
                if sub_name == "KeyValue":
                    getattr(msg, field_name).add(key=str(item[0]), value=str(item[1]))
                else:
                    _fill(getattr(msg, field_name).add(), sub_name, item)
        elif kind.startswith("enum:"):
            setattr(msg, field_name, int(value))
        else:
            setattr(msg, field_name, value)


def encode(block) -> bytes:
    """Serialize a block to protobuf bytes (deterministic)."""
    name = message_name(block)
    msg = CLASSES[name]()
    _fill(msg, name, block)
    return msg.SerializeToString(deterministic=True)


def _unfill(msg, name: str):
    cls = BLOCK_CLASSES[name]
    kwargs = {}
    for field_name, kind in MESSAGES[name]:
        value = getattr(msg, field_name)
        if kind.startswith("array:"):
            expected = np.dtype(kind[6:])
            if value.dtype != expected.str:
                raise CodecError(
                    f"{name}.{field_name}: expected dtype {expected.str}, got {value.dtype!r}"
                )
            shape = tuple(value.shape)
            count = int(np.prod(shape)) if shape else 0
            if count * expected.itemsize != len(value.data):
                raise CodecError(
                    f"{name}.{field_name}: {len(value.data)} bytes do not hold shape {shape}"
                )
            kwargs[field_name] = np.frombuffer(value.data, dtype=expected).reshape(shape)
        elif kind.startswith("repeated:"):
            sub_name = kind[9:]
            if sub_name == "KeyValue":
                kwargs[field_name] = {kv.key: kv.value for kv in value}
            else:
                kwargs[field_name] = tuple(_unfill(item, sub_name) for item in value)
        elif kind == "enum:CounterKind":
            kwargs[field_name] = B.CounterKind(value)
        else:
            kwargs[field_name] = value
    field_names = {f.name for f in dataclasses.fields(cls)}
    return cls(**{k: v for k, v in kwargs.items() if k in field_names})


def decode(name: str, data: bytes):
    """Block from protobuf bytes of message ``name`` (e.g. ``"CounterBlock"``)."""
    if name not in MESSAGES or name not in BLOCK_CLASSES:
        raise CodecError(f"unknown crankpress message {name!r}")
    msg = CLASSES[name]()
    msg.ParseFromString(data)
    return _unfill(msg, name)
