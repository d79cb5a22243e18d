"""Rewrite a cut-off recording whole: everything up to its last complete chunk."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from mcap.records import Attachment, Channel, Message, Metadata, Schema
from mcap.writer import CompressionType, Writer

from .output import atomic_output, check_output
from .reader import open_recording
from .recorder import PROFILE


@dataclass(frozen=True)
class RecoveryReport:
    """What :func:`recover` kept."""

    messages: int
    metadata: int
    attachments: int
    bytes_in: int
    last_time_ns: int
    was_complete: bool


def recover(src, dst, *, overwrite: bool = False) -> RecoveryReport:
    """Copy every complete record of ``src`` into a new, finished recording ``dst``.

    The messages keep their channels, log times and sequence numbers; chunks are
    re-formed. ``src`` is only read; ``dst`` must be another file (new unless
    ``overwrite``), written atomically (:mod:`crankpress.recording.output`).
    """
    src, dst = Path(src), Path(dst)
    check_output(dst, inputs=(src,), overwrite=overwrite, what="a recording")
    rec = open_recording(src, allow_incomplete=True)
    counts = dict(messages=0, metadata=0, attachments=0)
    last_time = 0
    schema_map: dict[int, int] = {}
    channel_map: dict[int, int] = {}
    with atomic_output(dst, inputs=(src,), overwrite=overwrite, what="a recording") as tmp, open(tmp, "wb") as out:
        writer = Writer(out, compression=CompressionType.ZSTD)
        writer.start(profile=PROFILE, library=f"crankpress recover of {src.name}")
        for record in rec._records():
            if isinstance(record, Schema) and record.id not in schema_map:
                schema_map[record.id] = writer.register_schema(record.name, record.encoding, record.data)
            elif isinstance(record, Channel) and record.id not in channel_map:
                channel_map[record.id] = writer.register_channel(
                    record.topic, record.message_encoding, schema_map[record.schema_id], record.metadata
                )
            elif isinstance(record, Metadata):
                writer.add_metadata(record.name, dict(record.metadata))
                counts["metadata"] += 1
            elif isinstance(record, Attachment):
                writer.add_attachment(
                    record.create_time, record.log_time, record.name, record.media_type, record.data
                )
                counts["attachments"] += 1
            elif isinstance(record, Message):
                writer.add_message(
                    channel_map[record.channel_id], record.log_time, record.data,
                    record.publish_time, record.sequence,
                )
                counts["messages"] += 1
                last_time = max(last_time, record.log_time)
        writer.finish()
    return RecoveryReport(
        bytes_in=src.stat().st_size, last_time_ns=last_time, was_complete=rec.complete, **counts
    )
