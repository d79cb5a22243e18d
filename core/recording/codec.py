"""Block <-> protobuf bytes, and which topic each block goes to.

The conversion is generic: a block's dataclass fields map by name onto the fields of
the message of the same name in :data:`crankpress.recording.schema.MESSAGES`.
Arrays travel as raw little-endian bytes (``np.frombuffer`` on the way back), so a round
trip is bit-exact and costs next to nothing at test-bed data rates.

Blocks are written with this release's schema and read with the schema the file embeds
(:func:`decoder_for_schema`): the file's field numbers decide which bytes are which field,
and the fields are matched to the block by name. A field the file has and the block does
not is ignored; a field the block has and the file does not takes the block's default
(an error when the block has none); a field whose type differs incompatibly is an error.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import operator
import struct
from collections.abc import Callable, Iterator
from typing import Any, NamedTuple

import numpy as np
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from google.protobuf.descriptor import FieldDescriptor as _FD

from . import blocks as B
from .schema import CLASSES, MESSAGES, PACKAGE, file_descriptor_set_bytes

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
    "MisfireCheck": "/derived/misfire",
}

#: Topic prefixes. Raw topics hold data as acquired; truth only exists in simulations.
RAW_PREFIX, TRUTH_PREFIX, DERIVED_PREFIX = "/raw/", "/truth/", "/derived/"


class CodecError(ValueError):
    """A message cannot be decoded into a block (wrong dtype, unknown schema ...)."""


def topic_for(block: B.Block) -> str:
    """The MCAP topic a block is recorded on."""
    name = type(block).__name__
    if isinstance(block, B.CounterBlock):
        return f"/raw/encoder/{block.channel}"
    if isinstance(block, B.ToothBlock):
        return f"/raw/teeth/{block.channel}"
    if isinstance(block, B.CanFrameBlock):
        return f"/raw/can/{block.channel}"
    try:
        return _FIXED_TOPICS[name]
    except KeyError:
        raise CodecError(f"no topic for block type {name}") from None


def message_name(block: B.Block) -> str:
    """Name of the protobuf message of a block."""
    name = type(block).__name__
    if name not in MESSAGES:
        raise CodecError(f"block type {name} has no schema")
    return name


def _array_parts(name: str, field_name: str, allowed: tuple[np.dtype, ...],
                 value: Any) -> tuple[np.dtype, np.ndarray]:
    """The dtype an ``array:`` field of message ``name`` is written with (one of ``allowed``)
    and its values as a C-contiguous array; raises :class:`CodecError` for a non-empty array
    of another dtype."""
    arr = np.asarray(value)
    dtype = next((d for d in allowed if arr.dtype == d), None)
    if dtype is None:
        if arr.size:  # never convert raw data silently
            raise CodecError(f"{name}.{field_name}: expected dtype "
                             f"{' or '.join(d.str for d in allowed)}, got {arr.dtype.str}")
        dtype = allowed[0]
        arr = arr.astype(dtype)
    return dtype, np.ascontiguousarray(arr)


def _fill(msg: Any, name: str, obj: Any) -> None:
    for _, field_name, kind in MESSAGES[name]:
        value = getattr(obj, field_name)
        if kind.startswith("array:"):
            dtype, arr = _array_parts(name, field_name, _dtypes(kind), value)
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


def _dtypes(kind: str) -> tuple[np.dtype, ...]:
    """The dtypes an ``array:`` field kind allows (the first is the default of an empty array)."""
    return tuple(np.dtype(d) for d in kind[6:].split(","))


def encode_reference(block: B.Block) -> bytes:
    """Serialize a block through the protobuf library's message classes (deterministic): the
    reference :func:`encode` writes the same bytes as, and what it falls back on."""
    name = message_name(block)
    msg = CLASSES[name]()
    _fill(msg, name, block)
    return msg.SerializeToString(deterministic=True)


# -- the encoding plan: protobuf's wire format written directly --------------------------
#
# A message is its set fields in field-number order (deterministic serialisation), each a key
# (varint of ``number << 3 | wire type``) and the value: a varint (wire type 0: integers,
# enums; negative ones as 64-bit two's complement), 8 little-endian bytes (1: double), or a
# length and that many bytes (2: strings, bytes, nested messages, packed repeated integers).
# proto3 leaves out a scalar that is zero (for a double: all bits zero, so -0.0 is written), an
# empty string and an empty repeated field; a nested message once set is written, even empty.

_U64 = 2**64 - 1
#: Field kind -> (lowest, highest) value protobuf accepts for a varint field of that kind.
_VARINT_RANGE = {"uint32": (0, 2**32 - 1), "uint64": (0, _U64), "int64": (-(2**63), 2**63 - 1),
                 "enum": (-(2**31), 2**31 - 1)}
_DOUBLE = struct.Struct("<d")
_ZERO_DOUBLE = bytes(8)
_ONE_BYTE_VARINTS = tuple(bytes((v,)) for v in range(128))


class _Unplanned(Exception):
    """A value the plan does not write itself (a type or range protobuf may convert or
    refuse): the block is serialised by :func:`encode_reference` instead."""


def _varint(value: int) -> bytes:
    """Protobuf's base-128 varint of a non-negative integer below 2**64."""
    if value < 128:
        return _ONE_BYTE_VARINTS[value]
    out = bytearray()
    while value >= 128:
        out.append((value & 127) | 128)
        value >>= 7
    out.append(value)
    return bytes(out)


def _key(number: int, wire_type: int) -> bytes:
    return _varint(number << 3 | wire_type)


#: A step of an encoding plan: appends one field's (or consecutive fields') wire bytes for ``obj``
#: to ``out`` (bytes, and arrays whose buffer is their data).
_Step = Callable[[Any, list], None]


def _doubles_step(names: list[str], keys: list[bytes]) -> _Step:
    """Consecutive double fields: read together, written in one ``struct`` call when none is zero."""
    getter = operator.attrgetter(*names)
    get = getter if len(names) > 1 else (lambda obj: (getter(obj),))
    packed = struct.Struct("<" + "".join(f"{len(k)}sd" for k in keys)).pack  # key, value, key, value ...
    template = [x for k in keys for x in (k, None)]
    pack = _DOUBLE.pack

    def step(obj: Any, out: list) -> None:
        values = get(obj)
        if 0.0 in values:  # some are left out: one by one
            for key, value in zip(keys, values, strict=True):
                data = pack(value)
                if data != _ZERO_DOUBLE:
                    out.append(key)
                    out.append(data)
        else:
            args = template.copy()
            args[1::2] = values
            out.append(packed(*args))

    return step


def _varint_step(field_name: str, key: bytes, low: int, high: int, is_enum: bool) -> _Step:
    """An integer or enum field (an enum is written as ``int(value)``, as the reference does)."""
    get = operator.attrgetter(field_name)

    def step(obj: Any, out: list) -> None:
        value = get(obj)
        if is_enum:
            value = int(value)
        elif type(value) is not int:
            if not isinstance(value, (int, np.integer)) or isinstance(value, bool):
                raise _Unplanned(field_name)  # protobuf refuses a bool, converts what it can
            value = int(value)
        if value:
            if not low <= value <= high:
                raise _Unplanned(field_name)
            out.append(key + (_ONE_BYTE_VARINTS[value] if 0 < value < 128 else _varint(value & _U64)))

    return step


def _string_step(field_name: str, key: bytes) -> _Step:
    get = operator.attrgetter(field_name)

    def step(obj: Any, out: list) -> None:
        value = get(obj)
        if type(value) is not str:
            raise _Unplanned(field_name)
        if value:
            data = value.encode()
            out.append(key + _varint(len(data)))
            out.append(data)

    return step


def _array_step(message: str, field_name: str, key: bytes, kind: str) -> _Step:
    """An ``array:`` field: an ``Array`` message of dtype, shape and the data (not copied here)."""
    allowed = _dtypes(kind)
    dtype_fields = {d: b"\x0a" + _varint(len(d.str)) + d.str.encode() for d in allowed}
    get = operator.attrgetter(field_name)

    def step(obj: Any, out: list) -> None:
        dtype, arr = _array_parts(message, field_name, allowed, get(obj))
        head = dtype_fields[dtype]
        if arr.ndim:
            if max(arr.shape) > 0xFFFFFFFF:
                raise _Unplanned(field_name)
            shape = b"".join([_varint(n) for n in arr.shape])
            head += b"\x12" + _varint(len(shape)) + shape
        size = arr.nbytes
        if size:
            head += b"\x1a" + _varint(size)
            out.append(key + _varint(len(head) + size) + head)
            out.append(arr)
        else:
            out.append(key + _varint(len(head)) + head)

    return step


def _repeated_step(field_name: str, key: bytes, plan: tuple[_Step, ...] | None) -> _Step:
    """A list of messages of ``plan``, or (``plan`` None) the ``KeyValue`` pairs of a dict or a
    list of pairs, written as ``str(key)``, ``str(value)``."""
    get = operator.attrgetter(field_name)

    def step(obj: Any, out: list) -> None:
        value = get(obj)
        if plan is None:
            items: Any = [_KeyValue(str(k), str(v)) for k, v in (value.items() if isinstance(value, dict) else value)]
            item_plan = _KEY_VALUE_PLAN
        else:
            items, item_plan = value, plan
        for item in items:
            sub: list = []
            for write in item_plan:
                write(item, sub)
            data = b"".join(sub)
            out.append(key + _varint(len(data)))
            out.append(data)

    return step


def _encode_plan(name: str) -> tuple[_Step, ...] | None:
    """The steps writing message ``name`` of this release's schema, in field-number order; None
    when the table has a field kind the plan does not write (the reference path serialises it)."""
    steps: list[_Step] = []
    run: tuple[list[str], list[bytes]] = ([], [])
    for number, field_name, kind in sorted(MESSAGES[name]):
        if kind == "double":
            run[0].append(field_name)
            run[1].append(_key(number, 1))
            continue
        if run[0]:
            steps.append(_doubles_step(*run))
            run = ([], [])
        base = kind.partition(":")[0]
        if base in _VARINT_RANGE:
            steps.append(_varint_step(field_name, _key(number, 0), *_VARINT_RANGE[base], base == "enum"))
        elif kind == "string":
            steps.append(_string_step(field_name, _key(number, 2)))
        elif base == "array":
            steps.append(_array_step(name, field_name, _key(number, 2), kind))
        elif kind == "repeated:KeyValue":
            steps.append(_repeated_step(field_name, _key(number, 2), None))
        elif base == "repeated":
            sub = _encode_plan(kind[9:])
            if sub is None:
                return None
            steps.append(_repeated_step(field_name, _key(number, 2), sub))
        else:  # bytes, repeated_uint32, message: not in a block's table
            return None
    if run[0]:
        steps.append(_doubles_step(*run))
    return tuple(steps)


class _KeyValue(NamedTuple):
    key: str
    value: str


_KEY_VALUE_PLAN: tuple[_Step, ...] = _encode_plan("KeyValue") or ()
#: Message name -> the plan writing a block of it (the blocks whose table the plan covers).
_ENCODE_PLANS = {name: plan for name in MESSAGES if name in BLOCK_CLASSES
                 for plan in (_encode_plan(name),) if plan is not None}


def encode_planned(block: Any) -> bytes:
    """The bytes of ``block`` by its encoding plan, without falling back; raises
    :class:`_Unplanned` (or what converting a value raises) where :func:`encode` falls back."""
    out: list = []
    for write in _ENCODE_PLANS[type(block).__name__]:
        write(block, out)
    return b"".join(out)


def encode(block: B.Block) -> bytes:
    """Serialize a block to protobuf bytes (deterministic).

    Written by the block type's encoding plan (protobuf's wire format directly, an array's
    data copied once), the same bytes as :func:`encode_reference`; a value the plan does not
    write itself (another type than the field's, out of range) goes through
    :func:`encode_reference`, which converts it or raises protobuf's error as before.
    """
    name = message_name(block)
    plan = _ENCODE_PLANS.get(name)
    if plan is not None:
        out: list = []
        try:
            for write in plan:
                write(block, out)
        except CodecError:
            raise
        except Exception:  # _Unplanned, or a value struct cannot pack: protobuf decides
            return encode_reference(block)
        return b"".join(out)
    return encode_reference(block)


class _Plan(NamedTuple):
    """How to build a block from a message: the block class and, per field the block takes
    from the message, ``(field name, how, detail)``."""

    name: str
    cls: type
    steps: tuple[tuple[str, str, Any], ...]
    #: The ``array:`` fields by the file's field number: ``(field name, the numbers of the
    #: Array message's dtype, shape and data)``; read by :func:`_split`.
    arrays: dict[int, tuple[str, tuple[int, int, int]]]
    #: The lists of messages (``repeated:``) by the file's field number: their name. They repeat
    #: from block to block (an AnalogBlock's channels), so each distinct bytes is decoded once.
    shared: dict[int, str]
    #: (field name, its bytes) -> the decoded tuple, of the ``shared`` fields (at most :data:`SHARED_KEPT`).
    memo: dict[tuple[str, bytes], tuple]


_INTEGERS = {_FD.TYPE_INT32, _FD.TYPE_INT64, _FD.TYPE_UINT32, _FD.TYPE_UINT64, _FD.TYPE_SINT32,
             _FD.TYPE_SINT64, _FD.TYPE_FIXED32, _FD.TYPE_FIXED64, _FD.TYPE_SFIXED32, _FD.TYPE_SFIXED64}
#: Field kind of the table -> the protobuf types a file may declare for it: the same values
#: come out (a wider or narrower integer, a float for a double), so the block is the same.
_COMPATIBLE = {
    "double": {_FD.TYPE_DOUBLE, _FD.TYPE_FLOAT},
    "uint32": _INTEGERS, "uint64": _INTEGERS, "int64": _INTEGERS, "repeated_uint32": _INTEGERS,
    "string": {_FD.TYPE_STRING},
    "bytes": {_FD.TYPE_BYTES},
    "enum": {_FD.TYPE_ENUM} | _INTEGERS,
    "message": {_FD.TYPE_MESSAGE},
}
_TYPE_NAMES = {getattr(_FD, n): n[5:].lower() for n in dir(_FD) if n.startswith("TYPE_")}


def _declared(fd: _FD) -> str:
    """A file's field as its .proto would declare it, e.g. ``repeated uint32`` or ``Array``."""
    what = fd.message_type.name if fd.message_type is not None else (
        fd.enum_type.name if fd.enum_type is not None else _TYPE_NAMES.get(fd.type, str(fd.type)))
    return f"repeated {what}" if fd.is_repeated else what


def _field_of(descriptor: Any, field_name: str, kind: str, *, required: bool) -> _FD | None:
    """The file's field ``field_name`` of message ``descriptor``, checked against ``kind``
    (None when absent and not required)."""
    fd = descriptor.fields_by_name.get(field_name)
    if fd is None:
        if required:
            raise CodecError(f"schema {descriptor.full_name}: field {field_name!r} ({kind}) is not in the "
                             "file's schema, and this crankpress has no default for it")
        return None
    base = "repeated_uint32" if kind == "repeated_uint32" else kind.partition(":")[0]
    base = "message" if base in ("array", "repeated") else base
    repeated = kind == "repeated_uint32" or kind.startswith("repeated:")
    if fd.type not in _COMPATIBLE[base] or fd.is_repeated != repeated:
        raise CodecError(f"schema {descriptor.full_name}: field {field_name!r} (number {fd.number}) is "
                         f"{_declared(fd)} in the file, this crankpress reads it as {kind}: "
                         "an incompatible change of the field's type")
    return fd


def _build_plan(name: str, descriptor: Any) -> _Plan:
    """The plan for block ``name`` from messages of ``descriptor`` (the file's, or this
    release's), matching fields by name; raises :class:`CodecError` naming schema and field."""
    cls = BLOCK_CLASSES[name]
    optional = {f.name for f in dataclasses.fields(cls)
                if f.default is not dataclasses.MISSING or f.default_factory is not dataclasses.MISSING}
    keep = {f.name for f in dataclasses.fields(cls)}
    steps: list[tuple[str, str, Any]] = []
    arrays: dict[int, tuple[str, tuple[int, int, int]]] = {}
    shared: dict[int, str] = {}
    for _, field_name, kind in MESSAGES[name]:
        if field_name not in keep:
            continue
        fd = _field_of(descriptor, field_name, kind, required=field_name not in optional)
        if fd is None:  # an older file: the block's default
            continue
        if kind.startswith("array:"):
            assert fd.message_type is not None  # an Array message: checked by _field_of
            dtype_fd, shape_fd, data_fd = (
                _field_of(fd.message_type, sub_name, sub_kind, required=True)
                for sub_name, sub_kind in (("dtype", "string"), ("shape", "repeated_uint32"), ("data", "bytes")))
            assert dtype_fd is not None and shape_fd is not None and data_fd is not None  # required: checked
            steps.append((field_name, "array", {d.str: d for d in _dtypes(kind)}))
            arrays[fd.number] = (field_name, (dtype_fd.number, shape_fd.number, data_fd.number))
        elif kind == "repeated:KeyValue":
            assert fd.message_type is not None  # a KeyValue message: checked by _field_of
            for sub_name in ("key", "value"):
                _field_of(fd.message_type, sub_name, "string", required=True)
            steps.append((field_name, "keyvalue", None))
        elif kind.startswith("repeated:"):
            steps.append((field_name, "repeated", _build_plan(kind[9:], fd.message_type)))
            shared[fd.number] = field_name
        elif kind == "enum:CounterKind":
            steps.append((field_name, "enum", {int(m): m for m in B.CounterKind}))
        else:
            steps.append((field_name, "plain", None))
    return _Plan(name, cls, tuple(steps), arrays, shared, {})


#: Message name -> the plan for messages of this release's schema.
_PLANS = {name: _build_plan(name, CLASSES[name].DESCRIPTOR) for name in MESSAGES if name in BLOCK_CLASSES}


def _array(plan: _Plan, field_name: str, allowed: dict, dtype_str: str, shape: tuple, data: Any) -> np.ndarray:
    """The read-only array of an ``Array`` message's dtype, shape and data (bytes, or a view of
    them: not copied unless misaligned for the dtype); :class:`CodecError` for a dtype the field
    does not allow or a size that does not match the shape."""
    dtype = allowed.get(dtype_str)
    if dtype is None:
        raise CodecError(f"{plan.name}.{field_name}: expected dtype {' or '.join(allowed)}, got {dtype_str!r}")
    if (math.prod(shape) if shape else 0) * dtype.itemsize != len(data):
        raise CodecError(f"{plan.name}.{field_name}: {len(data)} bytes do not hold shape {shape}")
    arr = np.frombuffer(data, dtype=dtype).reshape(shape)
    if not arr.flags.aligned:  # the data sits at an odd offset of the message: a copy numba takes as it is
        arr = arr.copy()
        arr.flags.writeable = False
    return arr


def _unfill(msg: Any, plan: _Plan, arrays: dict | None = None, shared: dict | None = None) -> Any:
    """The block of message ``msg`` by ``plan``; ``arrays`` and ``shared``: the ``array:`` fields
    and the bytes of the ``shared`` lists, split off the message's bytes already (:func:`_split`)."""
    kwargs: dict[str, Any] = {}
    for field_name, how, detail in plan.steps:
        if how == "array":
            parts = arrays.get(field_name) if arrays is not None else None
            if parts is None:
                value = getattr(msg, field_name)
                parts = (value.dtype, tuple(value.shape), value.data)
            kwargs[field_name] = _array(plan, field_name, detail, *parts)
        elif how == "repeated" and shared is not None and field_name in shared:
            key = (field_name, shared[field_name])
            items = plan.memo.get(key)
            if items is None:
                holder = type(msg)()
                holder.ParseFromString(key[1])
                items = tuple(_unfill(item, detail) for item in getattr(holder, field_name))
                if len(plan.memo) >= SHARED_KEPT:
                    plan.memo.clear()
                plan.memo[key] = items
            kwargs[field_name] = items
        else:
            value = getattr(msg, field_name)
            if how == "plain":
                kwargs[field_name] = value
            elif how == "repeated":
                kwargs[field_name] = tuple(_unfill(item, detail) for item in value)
            elif how == "keyvalue":
                kwargs[field_name] = {kv.key: kv.value for kv in value}
            else:  # an enum: its member (a value it does not have: the enum's own ValueError)
                member = detail.get(value)
                kwargs[field_name] = member if member is not None else B.CounterKind(value)
    return plan.cls(**kwargs)


#: Distinct lists of messages a plan keeps decoded (:attr:`_Plan.memo`); more clear the memo.
SHARED_KEPT = 64


class _Irregular(Exception):
    """Bytes :func:`_array_fields` leaves to the protobuf parser (which reads or refuses them)."""


def _read_varint(data: memoryview, pos: int) -> tuple[int, int]:
    """The varint at ``pos`` of ``data`` and the position after it."""
    byte = data[pos]
    if byte < 128:
        return byte, pos + 1
    value, shift = byte & 127, 7
    while True:
        pos += 1
        byte = data[pos]
        value |= (byte & 127) << shift
        if byte < 128:
            return value, pos + 1
        shift += 7
        if shift > 63:
            raise _Irregular("a varint of more than 10 bytes")


def _fields(data: memoryview) -> Iterator[tuple[int, int, int, int, int]]:
    """``(number, wire type, start of the field, start of its value, end)`` of each field of a
    message; the value of a length-delimited field (wire type 2) is ``data[start of value:end]``."""
    pos, end = 0, len(data)
    while pos < end:
        start = pos
        key, pos = _read_varint(data, pos)
        wire = key & 7
        value_start = pos
        if wire == 0:
            _, pos = _read_varint(data, pos)
        elif wire == 1:
            pos += 8
        elif wire == 5:
            pos += 4
        elif wire == 2:
            length, value_start = _read_varint(data, pos)
            pos = value_start + length
        else:  # groups, or no wire type at all
            raise _Irregular(f"wire type {wire}")
        if pos > end:
            raise _Irregular("a field runs past the message's end")
        yield key >> 3, wire, start, value_start, pos


def _split(plan: _Plan, data: bytes | memoryview) -> tuple[bytes, dict, dict]:
    """Split a message's bytes into its ``array:`` fields, read here without copying their data
    (``dtype``, ``shape``, a view of ``data``, by field name), the bytes of its ``shared`` lists (by
    field name), and the bytes of every other field, in order, for the protobuf parser: a message
    is the concatenation of its fields, so those bytes give the same values. Raises
    :class:`_Irregular` for what only the parser should judge (a repeated array field, which
    protobuf merges; an unpacked shape; malformed bytes)."""
    view = memoryview(data)
    rest: list = []
    arrays: dict[str, tuple[str, tuple, memoryview]] = {}
    shared: dict[str, list] = {}
    kept_from = 0
    try:
        for number, wire, start, value_start, end in _fields(view):
            listed = plan.shared.get(number)
            if listed is not None and wire == 2:
                shared.setdefault(listed, []).append(view[start:end])
                rest.append(view[kept_from:start])
                kept_from = end
                continue
            array = plan.arrays.get(number)
            if array is None:
                continue
            field_name, (dtype_number, shape_number, data_number) = array
            if wire != 2 or field_name in arrays:
                raise _Irregular(f"{field_name}: wire type {wire}, or given twice")
            dtype_str, values = "", view[0:0]
            shape: tuple[int, ...] = ()
            seen = set()
            inner = view[value_start:end]
            for sub, sub_wire, _, sub_start, sub_end in _fields(inner):
                if sub in seen or sub in (dtype_number, shape_number, data_number) and sub_wire != 2:
                    raise _Irregular(f"{field_name}: field {sub} of its Array given twice, or not packed")
                seen.add(sub)
                if sub == dtype_number:
                    dtype_str = str(inner[sub_start:sub_end], "utf-8")
                elif sub == shape_number:
                    packed, pos, shape_list = inner[sub_start:sub_end], 0, []
                    while pos < len(packed):
                        n, pos = _read_varint(packed, pos)
                        shape_list.append(n)
                    if pos != len(packed) or any(n > 0xFFFFFFFF for n in shape_list):
                        raise _Irregular(f"{field_name}: its shape")
                    shape = tuple(shape_list)
                elif sub == data_number:
                    values = inner[sub_start:sub_end]
            arrays[field_name] = (dtype_str, shape, values)
            rest.append(view[kept_from:start])
            kept_from = end
    except (IndexError, UnicodeDecodeError) as exc:  # cut off, or a dtype that is not UTF-8
        raise _Irregular(str(exc)) from None
    rest.append(view[kept_from:])
    return b"".join(rest), arrays, {name: b"".join(parts) for name, parts in shared.items()}


def _parse(cls: Any, plan: _Plan, data: bytes | memoryview) -> object:
    """The block of message bytes ``data``. A message with lists of messages (an AnalogBlock's
    channels) is split first (:func:`_split`): each distinct list decoded once, the arrays not
    copied, the rest parsed by protobuf; bytes the split leaves to the parser, and every other
    message, are parsed whole (there the parser's copy costs less than splitting in Python)."""
    msg = cls()
    if plan.shared:
        try:
            rest, arrays, shared = _split(plan, data)
        except _Irregular:
            pass
        else:
            msg.ParseFromString(rest)
            return _unfill(msg, plan, arrays, shared)
    msg.ParseFromString(data)
    return _unfill(msg, plan)


def decode(name: str, data: bytes) -> object:
    """Block from protobuf bytes of message ``name`` (e.g. ``"CounterBlock"``) written with
    this release's schema."""
    plan = _PLANS.get(name)
    if plan is None:
        raise CodecError(f"unknown crankpress message {name!r}")
    return _parse(CLASSES[name], plan, data)


def _decoder(cls: Any, plan: _Plan) -> Callable[[bytes], object]:
    def decode_message(data: bytes) -> object:
        return _parse(cls, plan, data)

    return decode_message


_OWN_SCHEMA = file_descriptor_set_bytes()


@functools.lru_cache(maxsize=64)
def _pool(schema_data: bytes) -> descriptor_pool.DescriptorPool:
    """A descriptor pool holding a schema's FileDescriptorSet (built once per schema)."""
    pool = descriptor_pool.DescriptorPool()
    try:
        for fd in descriptor_pb2.FileDescriptorSet.FromString(schema_data).file:
            pool.Add(fd)
    except Exception as exc:  # protobuf raises DecodeError, TypeError, ValueError ...
        raise CodecError(f"the schema data is not a protobuf FileDescriptorSet this crankpress can "
                         f"load ({type(exc).__name__}: {exc})") from None
    return pool


@functools.lru_cache(maxsize=256)
def decoder_for_schema(schema_name: str, schema_data: bytes) -> Callable[[bytes], object]:
    """A function decoding messages of an MCAP schema (``crankpress.v1.<Message>``, protobuf
    ``FileDescriptorSet`` bytes) into blocks, by the schema's own field numbers.

    Built once per schema (cached); a schema identical to this release's, or one without
    data (nothing to go by), takes this release's prebuilt classes. Raises
    :class:`CodecError` naming the schema (and the field) when the schema is not a
    crankpress message, cannot be loaded, lacks a field the block needs, or declares a
    field with an incompatible type.
    """
    package, _, name = schema_name.rpartition(".")
    if package != PACKAGE or name not in _PLANS:
        raise CodecError(f"unknown crankpress message {schema_name!r}")
    if not schema_data or schema_data == _OWN_SCHEMA:
        return _decoder(CLASSES[name], _PLANS[name])
    try:
        descriptor = _pool(schema_data).FindMessageTypeByName(schema_name)
    except KeyError:
        raise CodecError(f"schema {schema_name}: its data does not define {schema_name}") from None
    return _decoder(message_factory.GetMessageClass(descriptor), _build_plan(name, descriptor))
