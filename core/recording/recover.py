"""Rewrite a cut-off or damaged recording whole: every message of every intact chunk.

:func:`recover` scans the source with :func:`crankpress.recording.scan.scan` (which does
not trust the file's summary or footer, skips damaged chunks and resynchronises on the
next valid chunk) and writes a new, finished recording of everything that survived.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.records import Channel, Message, Schema
from mcap.writer import CompressionType, Writer

from .output import atomic_output, check_output
from .reader import RecordingError
from .recorder import PROFILE, ROOT_METADATA
from .scan import ChunkReport, Damage, ScanResult, iter_chunk_records, scan
from .schema import PACKAGE


@dataclass(frozen=True)
class RecoveryReport:
    """What :func:`recover` kept, and per chunk what was dropped and why."""

    messages: int
    metadata: int
    attachments: int
    bytes_in: int
    last_time_ns: int
    was_complete: bool  #: the source was finished and undamaged
    chunks: list[ChunkReport] = field(default_factory=list)
    damage: list[Damage] = field(default_factory=list)
    #: messages of intact chunks left out because no schema/channel definition survived
    orphan_messages: int = 0

    @property
    def dropped_chunks(self) -> list[ChunkReport]:
        return [c for c in self.chunks if not c.kept]


def _is_crankpress(res: ScanResult) -> bool:
    if any(m.name == ROOT_METADATA for _, m in res.metadata):
        return True
    schemas = {**res.summary_schemas, **res.schemas}
    return any(s.name.startswith(PACKAGE + ".") for s in schemas.values())


def recover(src: str | Path, dst: str | Path, *, overwrite: bool = False) -> RecoveryReport:
    """Copy every intact record of ``src`` into a new, finished recording ``dst``.

    The messages keep their channels, log times and sequence numbers; chunks are
    re-formed. ``src`` is only read; ``dst`` must be another file (new unless
    ``overwrite``), written atomically (:mod:`crankpress.recording.output`). Raises
    :class:`RecordingError` (naming the file) for a file that is not an MCAP file or not a
    crankpress recording; damage is never an exception, it is reported.
    """
    src, dst = Path(src), Path(dst)
    check_output(dst, inputs=(src,), overwrite=overwrite, what="a recording")
    res = scan(src)
    if not _is_crankpress(res):
        profile = res.header.profile if res.header else "?"
        raise RecordingError(
            f"{src}: no crankpress recording found in it (profile {profile!r}, no '{ROOT_METADATA}' "
            f"metadata and no {PACKAGE} schema in any readable record)"
        )
    if not any(m.name == ROOT_METADATA for _, m in res.metadata):
        raise RecordingError(
            f"{src}: its '{ROOT_METADATA}' metadata record (the recording's description) is damaged or "
            f"missing; the messages cannot be made into a recording without it"
        )
    counts = dict(messages=0, metadata=0, attachments=0, orphan_messages=0)
    last_time = 0
    schema_map: dict[int, int] = {}
    channel_map: dict[int, int] = {}

    with atomic_output(dst, inputs=(src,), overwrite=overwrite, what="a recording") as tmp, open(tmp, "wb") as out:
        writer = Writer(out, compression=CompressionType.ZSTD)
        writer.start(profile=PROFILE, library=f"crankpress recover of {src.name}")

        def schema_id(sid: int) -> int | None:
            if sid == 0:
                return 0
            if sid not in schema_map:
                s = res.schema(sid)
                if s is None:
                    return None
                schema_map[sid] = writer.register_schema(s.name, s.encoding, s.data)
            return schema_map[sid]

        def channel_id(ch: Channel | None) -> int | None:
            if ch is None:
                return None
            if ch.id not in channel_map:
                sid = schema_id(ch.schema_id)
                if sid is None:
                    return None
                channel_map[ch.id] = writer.register_channel(ch.topic, ch.message_encoding, sid, ch.metadata)
            return channel_map[ch.id]

        def message(record: Message) -> None:
            nonlocal last_time
            cid = channel_id(res.channel(record.channel_id))
            if cid is None:
                counts["orphan_messages"] += 1
                return
            writer.add_message(cid, record.log_time, record.data, record.publish_time, record.sequence)
            counts["messages"] += 1
            last_time = max(last_time, record.log_time)

        # everything in file order: metadata, attachments, loose messages and chunks
        events: list[tuple[int, str, Any]] = [(off, "metadata", m) for off, m in res.metadata]
        events += [(off, "attachment", a) for off, a in res.attachments]
        events += [(off, "message", m) for off, m in res.loose_messages]
        events += [(c.offset, "chunk", c) for c in res.kept_chunks]
        for _, kind, item in sorted(events, key=lambda e: e[0]):
            if kind == "metadata":
                writer.add_metadata(item.name, dict(item.metadata))
                counts["metadata"] += 1
            elif kind == "attachment":
                writer.add_attachment(item.create_time, item.log_time, item.name, item.media_type, item.data)
                counts["attachments"] += 1
            elif kind == "message":
                message(item)
            else:
                for record in iter_chunk_records(res, item):
                    if isinstance(record, Schema):
                        schema_id(record.id)
                    elif isinstance(record, Channel):
                        channel_id(res.channel(record.id))
                    elif isinstance(record, Message):
                        message(record)
        writer.finish()
    return RecoveryReport(
        bytes_in=res.size, last_time_ns=last_time, was_complete=res.complete and not res.damaged,
        chunks=list(res.chunks), damage=list(res.damage), **counts,
    )
