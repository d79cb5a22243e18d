"""Rewrite a cut-off or damaged recording whole: every message of every intact chunk, once.

:func:`recover` scans the source with :func:`crankpress.recording.scan.scan` (which does
not trust the file's summary or footer, skips damaged chunks and resynchronises on the
next valid chunk) and writes a new, finished recording of everything that survived.

A crash only ever cuts a recording short or damages bytes; it never adds data. What a
crash cannot leave is found and never merged into the output (:class:`Finding`): another
MCAP file after (or inside) the first (``cat a.mcap b.mcap``), a second recording
description or a changed metadata section, a schema or channel id defined again
differently, messages whose per-channel sequence number goes back (the recorder numbers
every channel 0, 1, 2, ...), a chunk copied byte for byte (:func:`_copies` keeps the copy
that stands in its place), and messages or metadata records repeated with the same
sequence number, log time and bytes. Log time alone is not a sign: a topic may hold its
messages in another order than time (a processed recording writes its cycle metrics
cylinder by cylinder), so only a sequence number that goes back counts, and the log times
on both sides are reported with it. Each new recording found starts a
:class:`FoundRecording`; the first one is written to ``dst`` with each of its messages
exactly once, and with ``split`` every further one to its own file (:func:`split_path`).
:meth:`RecoveryReport.in_words` says what was found in plain words (where the file was cut
off, which chunks were lost and how much data was kept).

:func:`leftovers` finds what an interrupted recording to ``NAME.mcap`` leaves beside it
when ``NAME.mcap`` itself was never written: ``NAME.mcap.<token>.partial`` (killed outright:
``kill -9``, power loss) and ``NAME.incomplete.mcap`` (Ctrl-C, SIGTERM).
"""

from __future__ import annotations

import re
import zlib
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

from mcap.opcode import Opcode
from mcap.records import Channel, Message, Schema
from mcap.writer import CompressionType, Writer

from ..wording import seconds
from .output import _name_max, atomic_output, check_output, incomplete_path, temp_name
from .reader import RecordingError
from .recorder import PROFILE, ROOT_METADATA
from .scan import ChunkReport, Damage, ScanResult, iter_chunk_records, scan
from .schema import PACKAGE

#: :attr:`Finding.kind` values.
ANOTHER_FILE = "another file"  #: an MCAP magic and Header after the first: files concatenated
NEW_RECORDING = "new recording"  #: metadata, schemas, channels or sequence numbers start again
REPEATED = "repeated"  #: messages or metadata records already kept, found again


@dataclass(frozen=True)
class Finding:
    """Something in the source that a crash cannot leave, where it is and what recover did with it."""

    offset: int  #: byte offset in the source (of the record, chunk or opening magic)
    kind: str  #: ANOTHER_FILE, NEW_RECORDING or REPEATED
    text: str  #: one line, without the offset

    def __str__(self) -> str:
        return f"byte {self.offset}: {self.text}"


@dataclass
class FoundRecording:
    """One recording found in the source: the first, or one that starts at ``start``."""

    number: int  #: 1 for the first, 2, 3, ... in file order
    start: int  #: byte offset where it starts (0 for the first)
    why: str = ""  #: what starts it (empty for the first)
    messages: int = 0
    chunks: int = 0  #: chunks that gave it messages
    metadata: int = 0
    attachments: int = 0
    orphan_messages: int = 0  #: messages whose schema/channel definition did not survive
    first_time_ns: int | None = None
    last_time_ns: int = 0
    has_description: bool = False  #: its root metadata record is there (it can be written)
    output: Path | None = None  #: where it was written (None: not written)


@dataclass(frozen=True)
class CutOff:
    """Where a file that was cut off while it was being written ends."""

    at: int  #: byte offset of the unfinished record (the file's size when it ends between records)
    size: int  #: the file's size in bytes
    chunk: bool  #: the unfinished record is a chunk

    @property
    def unfinished_bytes(self) -> int:
        return self.size - self.at


@dataclass(frozen=True)
class RecoveryReport:
    """What :func:`recover` kept, and per chunk what was dropped and why.

    ``messages``, ``metadata``, ``attachments``, ``last_time_ns`` and ``orphan_messages`` are
    those written to ``dst`` (the first recording); ``recordings`` lists every recording found."""

    messages: int
    metadata: int
    attachments: int
    bytes_in: int
    last_time_ns: int
    was_complete: bool  #: the source was one finished, undamaged recording
    chunks: list[ChunkReport] = field(default_factory=list)
    damage: list[Damage] = field(default_factory=list)
    #: messages of intact chunks left out because no schema/channel definition survived
    orphan_messages: int = 0
    recordings: list[FoundRecording] = field(default_factory=list)
    findings: list[Finding] = field(default_factory=list)
    repeated_messages: int = 0  #: messages found again and not kept twice
    #: where the file ends unfinished (None: it has its footer, or its end is damaged otherwise)
    cut_off: CutOff | None = None
    first_time_ns: int | None = None  #: log time of the first message written to ``dst``

    @property
    def kept_duration_s(self) -> float:
        """Seconds of data written to ``dst``: from its first to its last message's log time."""
        return 0.0 if self.first_time_ns is None else (self.last_time_ns - self.first_time_ns) / 1e9

    def in_words(self) -> list[str]:
        """What recover found and kept, one finding an item, in plain words (no byte range
        without what it means); unwrapped: the caller fits them to its lines."""
        lines = []
        for c in self.dropped_chunks:
            span = (f"log time {c.message_start_time / 1e9:.3f}-{c.message_end_time / 1e9:.3f} s"
                    if c.message_end_time else "its log time unknown")
            lines.append(f"a damaged chunk (bytes {c.offset}-{c.end}, {span}) was left out: {c.reason}; "
                         "the chunks after it are kept")
        in_chunks = [(c.offset, c.end) for c in self.dropped_chunks]
        cut = self.cut_off
        for d in self.damage:
            if cut is not None and d.end == cut.size and d.start >= cut.at:
                continue
            if any(lo <= d.start < hi for lo, hi in in_chunks):
                continue
            lines.append(f"bytes {d.start}-{d.end} ({d.end - d.start} B) could not be read: {d.reason}; "
                         "what follows them is kept")
        kept = f"{seconds(self.kept_duration_s)} of data"
        if not self.messages:
            lines.append("no complete chunk survived: only the recording's description (its metadata) is kept")
        elif cut is not None:
            if cut.unfinished_bytes == 0:
                lines.append("the file ends after its last complete chunk, without the summary and footer "
                             f"that a finished recording ends with (cut off while recording); all of it, {kept}, "
                             "is kept")
            else:
                what = "an unfinished chunk" if cut.chunk else "an unfinished record"
                lines.append(f"the file ends {cut.unfinished_bytes} B into {what} (cut off while writing it); "
                             f"everything up to the last complete chunk, {kept}, is kept")
        elif self.was_complete:
            lines.append(f"the file was finished and undamaged; all of it, {kept}, is kept")
        elif self.not_one_recording:
            lines.append(f"the first recording, {kept}, is kept")
        else:
            lines.append(f"the rest, {kept}, is kept")
        return lines

    @property
    def dropped_chunks(self) -> list[ChunkReport]:
        return [c for c in self.chunks if not c.kept]

    @property
    def only_cut_off(self) -> bool:
        """The source is one recording that was cut off while being written, and nothing else is wrong."""
        cut = self.cut_off
        return (cut is not None and not self.findings and not self.dropped_chunks
                and all(d.end == cut.size and d.start >= cut.at for d in self.damage))

    @property
    def not_one_recording(self) -> bool:
        """The source holds more than what one crashed recording leaves (any ``findings``)."""
        return bool(self.findings)

    @property
    def unwritten(self) -> list[FoundRecording]:
        """Recordings found but not written (all but the first without ``split``; any without a description)."""
        return [r for r in self.recordings if r.output is None]


def leftovers(path: str | Path) -> list[Path]:
    """What interrupted recordings to ``path`` left beside it, newest first: the temporary
    file of one killed outright (``NAME.<token>.partial``, :func:`~.output.temp_name`) and the
    file of one ended by Ctrl-C or SIGTERM (``NAME.incomplete.mcap``,
    :func:`~.output.incomplete_path`, or ``NAME.incomplete.<n>.mcap`` when that name was taken).
    Empty when there are none (or ``path``'s folder does not exist)."""
    path = Path(path)
    folder = path.parent
    kept = incomplete_path(path)
    numbered = re.compile(re.escape(kept.stem) + r"\.\d+" + re.escape(kept.suffix))  # AtomicOutput.abort's
    try:
        entries = list(folder.iterdir())
    except OSError:
        return []
    name_max = _name_max(folder)
    found = []
    for entry in entries:
        name = entry.name
        if name.endswith(".partial"):
            token = name[:-len(".partial")].rpartition(".")[2]
            match = name == temp_name(path.name, token, hidden=False, name_max=name_max)
        else:
            match = name == kept.name or numbered.fullmatch(name) is not None
        if match and entry.is_file():
            found.append(entry)
    return sorted(found, key=lambda p: (p.stat().st_mtime_ns, p.name), reverse=True)


def _cut_off(res: ScanResult) -> CutOff | None:
    """Where the file ends unfinished: a damaged range that runs to the end of a file without
    a footer, starting at an unfinished record (or of 0 B: it ends between records)."""
    if res.parts[-1].footer is not None or not res.damage or res.damage[-1].end != res.size:
        return None
    d = res.damage[-1]
    dropped_at_end = [c for c in res.dropped_chunks if c.offset == d.start]
    if dropped_at_end and dropped_at_end[0].end <= res.size:  # a whole chunk that fails: damage, not a cut
        return None
    with open(res.path, "rb") as f:
        f.seek(d.start)
        opcode = f.read(1)
    return CutOff(at=d.start, size=res.size, chunk=opcode == bytes([Opcode.CHUNK]))


def split_path(dst: str | Path, number: int) -> Path:
    """The file of the ``number``-th recording found in a source: ``dst`` itself for the first,
    ``NAME.2.mcap``, ``NAME.3.mcap``, ... beside it for the further ones."""
    dst = Path(dst)
    return dst if number == 1 else dst.with_name(f"{dst.stem}.{number}{dst.suffix}")


def _is_crankpress(res: ScanResult) -> bool:
    if any(m.name == ROOT_METADATA for _, m in res.metadata):
        return True
    return any(s.name.startswith(PACKAGE + ".") for p in res.parts
               for s in [*p.summary_schemas.values(), *p.schemas.values()])


def _data_key(record: Message) -> tuple[int, int]:
    return record.log_time, zlib.crc32(record.data)


class _Recording:
    """The state of one recording while the source is read: its definitions, the sequence
    numbers seen per topic, and its writer (None when it is only counted)."""

    def __init__(self, found: FoundRecording, part: int, first_in_part: bool) -> None:
        self.found = found
        self.part = part
        self.first_in_part = first_in_part  #: may use its file's summary for lost definitions
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.meta: dict[str, tuple[int, dict[str, str]]] = {}  # name -> (offset, value)
        self.last_seq: dict[str, tuple[int, int, int]] = {}  # topic -> (sequence, log_time, offset)
        self.seen: dict[str, dict[int, tuple[int, int]]] = {}  # topic -> sequence -> (log_time, crc)
        self.writer: Writer | None = None
        self.schema_map: dict[int, int] = {}
        self.channel_map: dict[int, int] = {}

    def conflict(self, records: list[Any]) -> str:
        """Why the definitions in ``records`` cannot belong to this recording ('' if they can)."""
        for r in records:
            if isinstance(r, Schema):
                known = self.schemas.get(r.id)
                if known is not None and (known.name, known.encoding, known.data) != (r.name, r.encoding, r.data):
                    return f"schema id {r.id} is defined again as {r.name} (it was {known.name})"
            elif isinstance(r, Channel):
                ch = self.channels.get(r.id)
                if ch is not None and (ch.topic, ch.schema_id, ch.message_encoding, ch.metadata) != (
                        r.topic, r.schema_id, r.message_encoding, r.metadata):
                    return f"channel id {r.id} is defined again as {r.topic} (it was {ch.topic})"
        return ""


def _chunk_bytes(res: ScanResult, chunk: ChunkReport) -> bytes:
    with open(res.path, "rb") as f:
        f.seek(chunk.offset)
        return f.read(chunk.end - chunk.offset)


def _copies(res: ScanResult) -> dict[int, int]:
    """Offset of each kept chunk that is a byte-for-byte copy of another -> offset of the copy kept.

    Of the copies, the one kept is the first whose sequence numbers continue those of the
    kept chunk before it (the recorder numbers each channel 0, 1, 2, ...: a chunk in its place
    starts every channel it shares with its predecessor at that one's last number + 1, and a
    chunk with none before it starts at 0), else the first in the file. So a chunk copied to
    before its own place is kept in its place, and the recording stays in order."""
    chunks = res.kept_chunks
    index = {c.offset: i for i, c in enumerate(chunks)}
    groups: dict[tuple, list[ChunkReport]] = {}
    for c in chunks:
        key = (res.part_at(c.offset), c.crc, c.uncompressed_size, c.end - c.offset, c.sequences)
        groups.setdefault(key, []).append(c)
    skip: dict[int, int] = {}
    for members in groups.values():
        if len(members) < 2:
            continue
        first = _chunk_bytes(res, members[0])
        same = [members[0]] + [c for c in members[1:] if _chunk_bytes(res, c) == first]
        if len(same) < 2:
            continue
        others = {c.offset for c in same}

        def fits(c: ChunkReport, others: set[int] = others) -> bool:
            i = index[c.offset] - 1
            while i >= 0 and chunks[i].offset in others:
                i -= 1
            if i < 0 or res.part_at(chunks[i].offset) != res.part_at(c.offset):
                return all(lo == 0 for _, lo, _ in c.sequences)
            last = {ch: hi for ch, _, hi in chunks[i].sequences}
            shared = [(ch, lo) for ch, lo, _ in c.sequences if ch in last]
            return bool(shared) and all(lo == last[ch] + 1 for ch, lo in shared)

        keep = next((c for c in same if fits(c)), same[0])
        skip.update({c.offset: keep.offset for c in same if c is not keep})
    return skip


def recover(src: str | Path, dst: str | Path, *, overwrite: bool = False, split: bool = False) -> RecoveryReport:
    """Copy every intact record of the first recording in ``src`` into a new, finished recording ``dst``.

    The messages keep their channels, log times and sequence numbers; chunks are
    re-formed. ``src`` is only read; ``dst`` must be another file (new unless
    ``overwrite``), written atomically (:mod:`crankpress.recording.output`). Anything a
    crash cannot leave (module docstring) is listed in :attr:`RecoveryReport.findings` and
    never merged in: a repeated message or metadata record is kept once, a further recording
    is left out, or, with ``split``, written to :func:`split_path` ``(dst, n)``. Raises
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
    if not any(m.name == ROOT_METADATA and res.part_at(off) == 0 for off, m in res.metadata):
        raise RecordingError(
            f"{src}: its '{ROOT_METADATA}' metadata record (the recording's description) is damaged or "
            f"missing; the messages cannot be made into a recording without it"
        )
    findings: list[Finding] = []
    recordings: list[_Recording] = []
    repeated = 0

    with ExitStack() as stack:

        def start(offset: int, part: int, why: str) -> _Recording:
            first_in_part = not recordings or recordings[-1].part != part
            r = _Recording(FoundRecording(len(recordings) + 1, offset, why), part, first_in_part)
            recordings.append(r)
            return r

        def writer(r: _Recording) -> Writer | None:
            """The recording's writer, opened at its first record (None: counted, not written)."""
            if r.writer is None and (r.found.number == 1 or split) and r.found.has_description:
                path = split_path(dst, r.found.number)
                tmp = stack.enter_context(atomic_output(path, inputs=(src,), overwrite=overwrite,
                                                        what="a recording"))
                out: BinaryIO = stack.enter_context(open(tmp, "wb"))
                r.writer = Writer(out, compression=CompressionType.ZSTD)
                what = "" if r.found.number == 1 else f", recording {r.found.number} in it"
                r.writer.start(profile=PROFILE, library=f"crankpress recover of {src.name}{what}")
                r.found.output = path
            return r.writer

        def schema_of(r: _Recording, sid: int) -> Schema | None:
            s = r.schemas.get(sid)
            return s if s is not None or not r.first_in_part else res.schema(sid, r.part)

        def channel_of(r: _Recording, cid: int) -> Channel | None:
            ch = r.channels.get(cid)
            return ch if ch is not None or not r.first_in_part else res.channel(cid, r.part)

        def ids(r: _Recording, w: Writer, ch: Channel) -> int | None:
            """The output's channel id for the source's channel (registered on first use)."""
            if ch.id not in r.channel_map:
                sid = ch.schema_id
                if sid != 0 and sid not in r.schema_map:
                    s = schema_of(r, sid)
                    if s is None:
                        return None
                    r.schema_map[sid] = w.register_schema(s.name, s.encoding, s.data)
                r.channel_map[ch.id] = w.register_channel(ch.topic, ch.message_encoding,
                                                          r.schema_map.get(sid, 0), ch.metadata)
            return r.channel_map[ch.id]

        def keep(r: _Recording, offset: int, m: Message) -> None:
            ch = channel_of(r, m.channel_id)
            topic = ch.topic if ch is not None else f"channel {m.channel_id}"
            r.last_seq[topic] = (m.sequence, m.log_time, offset)
            r.seen.setdefault(topic, {})[m.sequence] = _data_key(m)
            f = r.found
            if ch is None or (ch.schema_id != 0 and schema_of(r, ch.schema_id) is None):
                f.orphan_messages += 1
                return
            w = writer(r)
            if w is not None:
                cid = ids(r, w, ch)
                assert cid is not None  # its schema is known (checked above)
                w.add_message(cid, m.log_time, m.data, m.publish_time, m.sequence)
            f.messages += 1
            f.first_time_ns = m.log_time if f.first_time_ns is None else min(f.first_time_ns, m.log_time)
            f.last_time_ns = max(f.last_time_ns, m.log_time)

        def define(r: _Recording, defs: list[Any]) -> None:
            for d in defs:
                if isinstance(d, Schema):
                    r.schemas.setdefault(d.id, d)
                elif isinstance(d, Channel):
                    r.channels.setdefault(d.id, d)

        def messages(r: _Recording, offset: int, msgs: list[Message], defs: list[Any], what: str) -> _Recording:
            """Keep ``msgs`` (found at ``offset``, with the definitions ``defs``) in ``r``, or in the
            recording that starts with the first of them whose sequence number goes back."""
            nonlocal repeated
            why = r.conflict(defs)
            if why:
                findings.append(Finding(offset, NEW_RECORDING, f"{what}: {why}: another recording starts here"))
                r = start(offset, r.part, why)  # without a description: its root metadata did not come first
            define(r, defs)
            repeats: list[int] = []
            given: set[int] = set()
            for m in msgs:
                ch = channel_of(r, m.channel_id)
                topic = ch.topic if ch is not None else f"channel {m.channel_id}"
                last = r.last_seq.get(topic)
                if last is not None and m.sequence <= last[0]:
                    if r.seen.get(topic, {}).get(m.sequence) == _data_key(m):
                        repeats.append(m.sequence)
                        continue
                    step = (f"go back from {last[0]} to {m.sequence}" if m.sequence < last[0] else
                            f"repeat {m.sequence} with other data")
                    why = (f"the sequence numbers of {topic} {step} "
                           f"(log time {last[1] / 1e9:.3f} -> {m.log_time / 1e9:.3f} s)")
                    findings.append(Finding(offset, NEW_RECORDING, f"{what}: {why}: another recording starts here"))
                    r = start(offset, r.part, why)
                    define(r, defs)
                keep(r, offset, m)
                given.add(r.found.number)
            for x in recordings:
                x.found.chunks += x.found.number in given
            if repeats:
                repeated += len(repeats)
                whole = "all" if len(repeats) == len(msgs) else f"{len(repeats)} of"
                findings.append(Finding(offset, REPEATED, (
                    f"{what}: {whole} its {len(msgs)} messages repeat messages already kept (same channel, "
                    f"sequence number {min(repeats)}..{max(repeats)}, log time and bytes); kept once")))
            return r

        # everything in file order: metadata, attachments, loose messages and chunks
        events: list[tuple[int, str, Any]] = [(off, "metadata", m) for off, m in res.metadata]
        events += [(off, "attachment", a) for off, a in res.attachments]
        events += [(off, "message", m) for off, m in res.loose_messages]
        events += [(c.offset, "chunk", c) for c in res.kept_chunks]
        copies = _copies(res)
        r = start(0, 0, "")
        r.found.has_description = True
        for offset, kind, item in sorted(events, key=lambda e: e[0]):
            part = res.part_at(offset)
            if part != r.part:
                h = res.parts[part].header
                why = (f"another MCAP file starts at byte {res.parts[part].start} (header: profile "
                       f"{h.profile!r}, library {h.library!r})" if h else
                       f"another MCAP file starts at byte {res.parts[part].start} (its header is lost)")
                findings.append(Finding(res.parts[part].start, ANOTHER_FILE, why))
                r = start(res.parts[part].start, part, why)
            if kind == "metadata":
                value = dict(item.metadata)
                known = r.meta.get(item.name)
                # a recorder writes its root record once, first: another one starts a recording, even
                # when equal (it names only the format and the sections); another section equal to the
                # one kept is a repeated record
                if known is not None and known[1] == value and item.name != ROOT_METADATA:
                    findings.append(Finding(offset, REPEATED, (
                        f"metadata record '{item.name}' repeats the one at byte {known[0]}; kept once")))
                    continue
                if known is not None or (item.name == ROOT_METADATA and r.found.messages + r.found.metadata):
                    why = (f"a second '{item.name}' metadata record (the first at byte {known[0]})"
                           if known is not None else f"a '{ROOT_METADATA}' metadata record (a recording's "
                           f"description) after the recording's data")
                    findings.append(Finding(offset, NEW_RECORDING, f"{why}: another recording starts here"))
                    r = start(offset, part, why)
                r.meta[item.name] = (offset, value)
                if item.name == ROOT_METADATA:
                    r.found.has_description = True
                w = writer(r)
                if w is not None:
                    w.add_metadata(item.name, value)
                r.found.metadata += 1
            elif kind == "attachment":
                w = writer(r)
                if w is not None:
                    w.add_attachment(item.create_time, item.log_time, item.name, item.media_type, item.data)
                r.found.attachments += 1
            elif kind == "message":
                r = messages(r, offset, [item], [], f"message record at byte {offset}")
            elif item.offset in copies:
                findings.append(Finding(offset, REPEATED, (
                    f"chunk at bytes {item.offset}-{item.end} is a copy of the chunk at byte {copies[item.offset]} "
                    f"(the same bytes, {item.messages} messages); kept once, at byte {copies[item.offset]}")))
                repeated += item.messages
            else:
                records = list(iter_chunk_records(res, item))
                msgs = [x for x in records if isinstance(x, Message)]
                defs = [x for x in records if isinstance(x, (Schema, Channel))]
                r = messages(r, offset, msgs, defs, f"chunk at bytes {item.offset}-{item.end}")
        for rec in recordings:
            if rec.writer is not None:
                rec.writer.finish()
    first = recordings[0].found
    return RecoveryReport(
        messages=first.messages, metadata=first.metadata, attachments=first.attachments,
        orphan_messages=first.orphan_messages, last_time_ns=first.last_time_ns,
        bytes_in=res.size, was_complete=res.complete and not res.damaged and not findings,
        chunks=list(res.chunks), damage=list(res.damage),
        recordings=[x.found for x in recordings], findings=findings, repeated_messages=repeated,
        cut_off=_cut_off(res), first_time_ns=first.first_time_ns,
    )
