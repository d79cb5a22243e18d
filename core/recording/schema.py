"""Protobuf schemas of the recording format, built from one field table.

The table :data:`MESSAGES` is the single definition of every message: the protobuf
descriptors embedded in each MCAP file, the ``.proto`` text in docs/ and the block codec
(:mod:`crankpress.recording.codec`) are all generated from it, so they cannot disagree.
No generated ``_pb2`` code and no protoc are needed.

Field kinds
    ``double``, ``uint32``, ``uint64``, ``int64``, ``string``: scalars.
    ``array:<dtype>``: a bulk numpy array, stored as an ``Array`` message whose ``data``
    is the raw little-endian bytes, with ``dtype`` (numpy ``str``) and ``shape`` beside.
    ``array:<d1>,<d2>,...``: the same, of any one of the listed dtypes (the ``Array``
    says which).
    ``enum:<Name>``: an enum from :data:`ENUMS`.
    ``message:<Name>``: a nested message; ``repeated:<Name>`` a list of them.
"""

from __future__ import annotations

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

PACKAGE = "crankpress.v1"

ENUMS = {
    "CounterKind": [("COUNTER_KIND_UNSPECIFIED", 0), ("EDGE_TIMESTAMP", 1), ("PERIOD", 2)],
}

#: The leading fields of TruthCycle and CycleMetrics (blocks._CombustionFigures): which
#: cycle and cylinder, its firing TDC and its pressure figures.
_COMBUSTION_FIGURES = [
    ("cycle", "int64"),
    ("cylinder", "uint32"),
    ("firing_tdc_deg", "double"),
    ("pmax_bar", "double"),
    ("theta_pmax_deg", "double"),
    ("imep_net_bar", "double"),
    ("imep_gross_bar", "double"),
    ("pmep_bar", "double"),
]

#: message name -> list of (field name, kind). Field numbers are positions (1-based):
#: append new fields at the end only, never reorder (old recordings must stay readable).
MESSAGES = {
    "Array": [("dtype", "string"), ("shape", "repeated_uint32"), ("data", "bytes")],
    "KeyValue": [("key", "string"), ("value", "string")],
    "CounterBlock": [
        ("channel", "string"),
        ("kind", "enum:CounterKind"),
        ("timebase_hz", "double"),
        ("bits", "uint32"),
        ("first_edge", "uint64"),
        ("time_s", "double"),
        ("ticks", "array:<u4"),
    ],
    "AnalogChannel": [
        ("name", "string"),
        ("unit", "string"),
        ("volts_per_code", "double"),
        ("volts_offset", "double"),
        ("unit_per_volt", "double"),
        ("unit_offset", "double"),
        ("sensor", "string"),
    ],
    "AnalogBlock": [
        ("channels", "repeated:AnalogChannel"),
        ("sample_rate_hz", "double"),
        ("first_sample", "uint64"),
        ("time_s", "double"),
        ("codes", "array:<i2,<f4,<f8"),  # int16 ADC codes, or float samples (format version 2)
    ],
    "Setpoint": [
        ("time_s", "double"),
        ("speed_rpm", "double"),
        ("load_nm", "double"),
        ("mode", "string"),
    ],
    "TruthKinematics": [
        ("theta0_deg", "double"),
        ("step_deg", "double"),
        ("time_s", "double"),
        ("t_s", "array:<f8"),
        ("omega_rad_s", "array:<f8"),
        ("alpha_rad_s2", "array:<f8"),
    ],
    "TruthPressure": [
        ("theta0_deg", "double"),
        ("step_deg", "double"),
        ("time_s", "double"),
        ("pressure_bar", "array:<f4"),
    ],
    "TruthCycle": [
        *_COMBUSTION_FIGURES,
        ("heat_j", "double"),
        ("soc_deg", "double"),
        ("duration_deg", "double"),
        ("time_s", "double"),
    ],
    "TruthEncoder": [("mark_deg", "array:<f8"), ("time_s", "double")],
    "Marker": [
        ("time_s", "double"),
        ("kind", "string"),
        ("detail", "string"),
        ("topic", "string"),
        ("extra", "repeated:KeyValue"),
    ],
    "Kinematics": [
        ("segment", "int64"),
        ("first_index", "int64"),
        ("step_deg", "double"),
        ("frame_offset_deg", "double"),
        ("t_s", "array:<f8"),
        ("omega_rad_s", "array:<f8"),
        ("alpha_rad_s2", "array:<f8"),
        ("omega_raw_rad_s", "array:<f8"),
        ("alpha_raw_rad_s2", "array:<f8"),
        ("time_s", "double"),
    ],
    "CylinderPressure": [
        ("cycle", "int64"),
        ("theta0_deg", "double"),
        ("step_deg", "double"),
        ("pressure_bar", "array:<f8"),
        ("time_s", "double"),
    ],
    "MergedPressure": [
        ("cycle", "int64"),
        ("theta0_deg", "double"),
        ("step_deg", "double"),
        ("pressure_bar", "array:<f8"),
        ("time_s", "double"),
    ],
    "CycleMetrics": [
        *_COMBUSTION_FIGURES,
        ("mfb10_deg", "double"),
        ("mfb50_deg", "double"),
        ("mfb90_deg", "double"),
        ("time_s", "double"),
        ("source", "string"),
    ],
    # -- appended with the acquisition adapters (CAN, TDMS, sampled signals) --
    "ToothBlock": [
        ("channel", "string"),
        ("timer_hz", "double"),
        ("bits", "uint32"),
        ("first_tooth", "uint64"),
        ("ticks", "array:<u4"),
        ("gap", "array:|u1"),
        ("teeth", "uint32"),
        ("missing", "uint32"),
        ("time_s", "double"),
    ],
    "CanFrameBlock": [
        ("channel", "string"),
        ("timestamp_s", "array:<f8"),
        ("arbitration_id", "array:<u4"),
        ("dlc", "array:|u1"),
        ("data", "array:|u1"),
        ("is_fd", "array:|u1"),
        ("is_extended", "array:|u1"),
        ("time_s", "double"),
    ],
}

_F = descriptor_pb2.FieldDescriptorProto
_SCALARS = {
    "double": _F.TYPE_DOUBLE,
    "uint32": _F.TYPE_UINT32,
    "uint64": _F.TYPE_UINT64,
    "int64": _F.TYPE_INT64,
    "string": _F.TYPE_STRING,
    "bytes": _F.TYPE_BYTES,
}


def file_descriptor() -> descriptor_pb2.FileDescriptorProto:
    """The FileDescriptorProto holding every crankpress message."""
    fdp = descriptor_pb2.FileDescriptorProto(
        name="crankpress/v1/recording.proto", package=PACKAGE, syntax="proto3"
    )
    for name, values in ENUMS.items():
        enum = fdp.enum_type.add(name=name)
        for value_name, number in values:
            enum.value.add(name=value_name, number=number)
    for name, fields in MESSAGES.items():
        msg = fdp.message_type.add(name=name)
        for number, (field_name, kind) in enumerate(fields, start=1):
            f = msg.field.add(name=field_name, number=number, label=_F.LABEL_OPTIONAL)
            if kind in _SCALARS:
                f.type = _SCALARS[kind]
            elif kind == "repeated_uint32":
                f.type, f.label = _F.TYPE_UINT32, _F.LABEL_REPEATED
            elif kind.startswith("array:"):
                f.type, f.type_name = _F.TYPE_MESSAGE, f".{PACKAGE}.Array"
            elif kind.startswith("enum:"):
                f.type, f.type_name = _F.TYPE_ENUM, f".{PACKAGE}.{kind[5:]}"
            elif kind.startswith("message:"):
                f.type, f.type_name = _F.TYPE_MESSAGE, f".{PACKAGE}.{kind[8:]}"
            elif kind.startswith("repeated:"):
                f.type, f.type_name = _F.TYPE_MESSAGE, f".{PACKAGE}.{kind[9:]}"
                f.label = _F.LABEL_REPEATED
            else:  # pragma: no cover - table error
                raise ValueError(f"{name}.{field_name}: unknown field kind {kind!r}")
    return fdp


def file_descriptor_set_bytes() -> bytes:
    """Serialized FileDescriptorSet: the MCAP schema data of every crankpress channel."""
    fds = descriptor_pb2.FileDescriptorSet()
    fds.file.append(file_descriptor())
    return fds.SerializeToString(deterministic=True)


def _build_classes() -> dict:
    pool = descriptor_pool.DescriptorPool()
    fd = pool.Add(file_descriptor())
    return {
        name: message_factory.GetMessageClass(fd.message_types_by_name[name])
        for name in MESSAGES
    }


#: Message name -> protobuf message class.
CLASSES = _build_classes()


def full_name(message: str) -> str:
    """Fully qualified protobuf name, used as the MCAP schema name."""
    return f"{PACKAGE}.{message}"


def proto_text() -> str:
    """The schemas as ``.proto`` source, for the format documentation."""
    lines = ['syntax = "proto3";', f"package {PACKAGE};", ""]
    for name, values in ENUMS.items():
        lines.append(f"enum {name} {{")
        lines += [f"  {v} = {n};" for v, n in values]
        lines += ["}", ""]
    for name, fields in MESSAGES.items():
        lines.append(f"message {name} {{")
        for number, (field_name, kind) in enumerate(fields, start=1):
            if kind == "repeated_uint32":
                decl = "repeated uint32"
            elif kind.startswith("array:"):
                decl = f"Array /* dtype {' or '.join(kind[6:].split(','))} */"
            elif kind.startswith("repeated:"):
                decl = f"repeated {kind[9:]}"
            else:
                decl = kind.split(":")[-1]
            lines.append(f"  {decl} {field_name} = {number};")
        lines += ["}", ""]
    return "\n".join(lines)
