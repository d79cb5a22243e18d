"""Block <-> protobuf bytes, and which topic each block goes to.

The conversion is generic: a block's dataclass fields map by name onto the fields of
the message of the same name in :data:`crankpress.recording.schema.MESSAGES`.
Arrays travel as raw little-endian bytes (``np.frombuffer`` on the way back), so a round
trip is bit-exact and costs next to nothing at test-bed data rates.
"""

from __future__ import annotations

import dataclasses
import math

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
            allowed = _dtypes(kind)
            arr = np.asarray(value)
            dtype = next((d for d in allowed if arr.dtype == d), None)
            if dtype is None:
                if arr.size:  # never convert raw data silently
                    raise CodecError(f"{name}.{field_name}: expected dtype "
                                     f"{' or '.join(d.str for d in allowed)}, got {arr.dtype.str}")
                dtype = allowed[0]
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


def _dtypes(kind: str) -> tuple:
    """The dtypes an ``array:`` field kind allows (the first is the default of an empty array)."""
    return tuple(np.dtype(d) for d in kind[6:].split(","))


def encode(block) -> bytes:
    """Serialize a block to protobuf bytes (deterministic)."""
    name = message_name(block)
    msg = CLASSES[name]()
    _fill(msg, name, block)
    return msg.SerializeToString(deterministic=True)


def _plan(name: str) -> tuple:
    """How to build the block of message ``name``: its class and, per field kept by the
    class, (field name, kind, detail) - worked out once per message type."""
    plan = _PLANS.get(name)
    if plan is None:
        cls = BLOCK_CLASSES[name]
        keep = {f.name for f in dataclasses.fields(cls)}
        steps = []
        for field_name, kind in MESSAGES[name]:
            if field_name not in keep:
                continue
            if kind.startswith("array:"):
                steps.append((field_name, "array", {d.str: d for d in _dtypes(kind)}))
            elif kind.startswith("repeated:"):
                steps.append((field_name, "keyvalue" if kind[9:] == "KeyValue" else "repeated", kind[9:]))
            elif kind == "enum:CounterKind":
                steps.append((field_name, "enum", B.CounterKind))
            else:
                steps.append((field_name, "plain", None))
        plan = _PLANS[name] = (cls, tuple(steps))
    return plan


_PLANS: dict = {}


def _unfill(msg, name: str):
    cls, steps = _plan(name)
    kwargs = {}
    for field_name, how, detail in steps:
        value = getattr(msg, field_name)
        if how == "plain":
            kwargs[field_name] = value
        elif how == "array":
            dtype = detail.get(value.dtype)
            if dtype is None:
                raise CodecError(
                    f"{name}.{field_name}: expected dtype {' or '.join(detail)}, got {value.dtype!r}"
                )
            shape = tuple(value.shape)
            data = value.data
            if (math.prod(shape) if shape else 0) * dtype.itemsize != len(data):
                raise CodecError(
                    f"{name}.{field_name}: {len(data)} bytes do not hold shape {shape}"
                )
            kwargs[field_name] = np.frombuffer(data, dtype=dtype).reshape(shape)
        elif how == "repeated":
            kwargs[field_name] = tuple(_unfill(item, detail) for item in value)
        elif how == "keyvalue":
            kwargs[field_name] = {kv.key: kv.value for kv in value}
        else:
            kwargs[field_name] = detail(value)
    return cls(**kwargs)


def decode(name: str, data: bytes):
    """Block from protobuf bytes of message ``name`` (e.g. ``"CounterBlock"``)."""
    if name not in MESSAGES or name not in BLOCK_CLASSES:
        raise CodecError(f"unknown crankpress message {name!r}")
    msg = CLASSES[name]()
    msg.ParseFromString(data)
    return _unfill(msg, name)
