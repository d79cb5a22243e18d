"""Walk an MCAP file record by record, check every chunk, and find what survives damage.

:func:`scan` does not trust the file: it reads each record's opcode (1 byte) and length
(uint64 LE) from after the magic, checks the length against the file size, parses the
record, and for a Chunk decompresses it (zstd, lz4 or none), checks its size and its
``uncompressed_crc`` (CRC32) and parses every record inside. A record that does not
parse is *damage*: the scan searches forward for the next plausible Chunk record
(opcode 0x06, a length that fits, a header whose fields agree, a known compression and
a CRC that validates) and goes on from there, so the chunks after damage are kept. A
Chunk whose record is whole but whose content fails (CRC mismatch, bad zstd frame) is
dropped and the scan continues right after it. The summary and the footer are checked
too (the footer's ``summary_crc``) but never needed: schemas and channels come from any
intact chunk (or, failing that, from the summary), metadata and attachments from the
data section (or the summary's indexes).

Another MCAP file written after (or into) the first one is found where its opening magic
and Header record stand: at a record boundary (0x89, the magic's first byte, is no
opcode), inside a damaged range, or inside a chunk it cut off (the scan goes on at its
magic rather than after the chunk), or as a second Header record whose magic is lost. The
scan then goes on in that file's :class:`FilePart`: its ids, and its summary's offsets
(counted from its own opening), are its own.

The result, :class:`ScanResult`, says per chunk what was kept and what was dropped and
why, and which byte ranges are damaged. :func:`iter_chunk_records` reads a kept chunk
again (the scan keeps no messages, so memory does not grow with the file).
"""

from __future__ import annotations

import bisect
import mmap
import struct
import zlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path
from typing import Any

import zstandard
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    McapRecord,
    Message,
    MessageIndex,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

try:  # lz4 is optional (crankpress writes zstd)
    import lz4.frame as _lz4
except ImportError:  # pragma: no cover
    _lz4 = None

MCAP_MAGIC = b"\x89MCAP0\r\n"
#: A file's bytes: read into memory or mapped.
Buffer = bytes | mmap.mmap
_HEAD = struct.Struct("<BQ")  # opcode, length
_CHUNK_FIXED = struct.Struct("<QQQII")  # start, end, uncompressed size, crc, compression length
#: Chunks larger than this (uncompressed) are taken for damage rather than allocated.
MAX_CHUNK_BYTES = 1 << 31
_COMPRESSIONS = {"", "zstd", "lz4"}

# top-level records parsed with mcap's own readers; the parse must use the whole length
_READERS: dict[int, Callable[[ReadDataStream], McapRecord]] = {  # an int looks up its Opcode (IntEnum)
    Opcode.HEADER: Header.read,
    Opcode.SCHEMA: Schema.read,
    Opcode.CHANNEL: Channel.read,
    Opcode.MESSAGE_INDEX: MessageIndex.read,
    Opcode.CHUNK_INDEX: ChunkIndex.read,
    Opcode.ATTACHMENT_INDEX: AttachmentIndex.read,
    Opcode.STATISTICS: Statistics.read,
    Opcode.METADATA: Metadata.read,
    Opcode.METADATA_INDEX: MetadataIndex.read,
    Opcode.SUMMARY_OFFSET: SummaryOffset.read,
    Opcode.DATA_END: DataEnd.read,
    Opcode.FOOTER: Footer.read,
}


class _Bad(Exception):
    """A record does not parse; the message says why."""


@dataclass(frozen=True)
class ChunkReport:
    """One Chunk record found in the file: where, what it holds, kept or why dropped."""

    offset: int  #: byte offset of the record (its opcode byte)
    end: int  #: byte offset just after the record
    kept: bool
    reason: str = ""  #: why it was dropped (empty when kept), or a note on a kept chunk
    messages: int = 0
    message_start_time: int = 0
    message_end_time: int = 0
    compression: str = ""
    uncompressed_size: int = 0
    crc: int = 0  #: its uncompressed CRC32 as stored (validated when kept)
    #: (channel id, first, last sequence number) of each channel with messages in a kept chunk
    sequences: tuple[tuple[int, int, int], ...] = ()


@dataclass(frozen=True)
class Damage:
    """A byte range ``[start, end)`` that could not be read, and why."""

    start: int
    end: int
    reason: str

    def __str__(self) -> str:
        if self.end == self.start:  # nothing unreadable: something missing at this byte
            return f"at byte {self.start}: {self.reason}"
        return f"bytes {self.start}-{self.end} ({self.end - self.start} B): {self.reason}"


@dataclass
class FilePart:
    """One MCAP file inside the scanned file: the whole file, or one of several concatenated.

    Ids and the summary's offsets are the part's own (a summary's offsets count from the
    part's opening magic, ``start``)."""

    index: int  #: 0 for the file's own opening; 1, 2, ... for each further MCAP file found in it
    start: int  #: byte offset of its opening magic (or of its Header record, when the magic is lost)
    header: Header | None = None
    #: schemas and channels defined in the part's intact chunks (first definition wins)
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    #: schemas and channels of the part's summary section (used when no intact chunk defines one)
    summary_schemas: dict[int, Schema] = field(default_factory=dict)
    summary_channels: dict[int, Channel] = field(default_factory=dict)
    chunk_indexes: list[ChunkIndex] = field(default_factory=list)
    metadata_indexes: list[MetadataIndex] = field(default_factory=list)
    footer: Footer | None = None
    footer_pos: int = 0  #: byte offset of the footer record
    complete: bool = False  #: footer and closing magic present and the summary CRC valid


@dataclass
class ScanResult:
    """What :func:`scan` found. Records are in file order; ids are those of the part (file) holding them."""

    path: Path
    size: int
    chunks: list[ChunkReport] = field(default_factory=list)
    damage: list[Damage] = field(default_factory=list)
    #: the MCAP files found in it, in file order: one, unless files were concatenated
    parts: list[FilePart] = field(default_factory=lambda: [FilePart(0, 0)])
    #: (offset, record) of top-level Metadata, Attachment and Message records
    metadata: list[tuple[int, Metadata]] = field(default_factory=list)
    attachments: list[tuple[int, Attachment]] = field(default_factory=list)
    loose_messages: list[tuple[int, Message]] = field(default_factory=list)

    @property
    def header(self) -> Header | None:
        return self.parts[0].header

    @property
    def complete(self) -> bool:
        """One MCAP file, with its footer, closing magic and a valid summary CRC."""
        return len(self.parts) == 1 and self.parts[0].complete

    @property
    def damaged(self) -> bool:
        return bool(self.damage) or len(self.parts) > 1 or any(not c.kept for c in self.chunks) or any(
            c.reason for c in self.chunks)

    def part_at(self, offset: int) -> int:
        """Index of the part (MCAP file) that holds the byte at ``offset``."""
        return bisect.bisect_right([p.start for p in self.parts], offset) - 1

    @property
    def kept_chunks(self) -> list[ChunkReport]:
        return [c for c in self.chunks if c.kept]

    @property
    def dropped_chunks(self) -> list[ChunkReport]:
        return [c for c in self.chunks if not c.kept]

    def kept_messages(self) -> int:
        return sum(c.messages for c in self.kept_chunks) + len(self.loose_messages)

    def channel(self, channel_id: int, part: int = 0) -> Channel | None:
        p = self.parts[part]
        return p.channels.get(channel_id) or p.summary_channels.get(channel_id)

    def schema(self, schema_id: int, part: int = 0) -> Schema | None:
        p = self.parts[part]
        return p.schemas.get(schema_id) or p.summary_schemas.get(schema_id)

    def summary_line(self) -> str:
        """One line: damaged ranges, dropped chunks and what recover would keep."""
        lost = sum(r.end - r.start for r in self.damage)
        kept = self.kept_chunks
        files = ""
        if len(self.parts) > 1:
            files = (f"{len(self.parts)} MCAP files one after the other (further ones start at byte(s) "
                     f"{', '.join(str(p.start) for p in self.parts[1:])}); ")
            kept = [c for c in kept if self.part_at(c.offset) == 0]
        from ..wording import plural

        return (f"{self.path}: {files}damaged: {plural(len(self.damage), 'byte range')}, {lost} B, "
                f"{len(self.dropped_chunks)} of {plural(len(self.chunks), 'chunk')} unreadable; "
                f"`crankpress recover` would keep {plural(len(kept), 'chunk')}, "
                f"{plural(sum(c.messages for c in kept), 'message')}" + (" of the first" if files else ""))


def _parse(data: bytes, opcode: int, length: int) -> McapRecord:
    """Parse one top-level record body with mcap's reader; it must use exactly ``length``."""
    stream = ReadDataStream(BytesIO(data))
    try:
        if opcode == Opcode.MESSAGE:
            if length < 22:
                raise _Bad(f"message record of {length} B is shorter than its 22 B header")
            record = Message.read(stream, length)
        elif opcode == Opcode.ATTACHMENT:
            record = Attachment.read(stream)
            if zlib.crc32(data[:-4]) != struct.unpack_from("<I", data, len(data) - 4)[0] and data[-4:] != bytes(4):
                raise _Bad("attachment CRC mismatch")
        else:
            record = _READERS[opcode](stream)
    except _Bad:
        raise
    except Exception as exc:  # struct.error, EndOfFile, UnicodeDecodeError, ...
        raise _Bad(f"{Opcode(opcode).name.lower()} record does not parse ({type(exc).__name__})") from None
    if stream.count != length:
        raise _Bad(f"{Opcode(opcode).name.lower()} record is {length} B but its fields take {stream.count} B")
    return record


def _chunk_header(buf: Buffer, pos: int, size: int) -> dict[str, Any]:
    """The fields of a Chunk record at ``pos`` if its header is consistent, else raise _Bad."""
    if pos + 9 > size:
        raise _Bad("chunk record header cut off")
    opcode, length = _HEAD.unpack_from(buf, pos)
    body = pos + 9
    if body + length > size:
        raise _Bad(f"chunk record of {length} B runs past the end of the file ({size} B): truncated")
    if length < _CHUNK_FIXED.size + 8:
        raise _Bad(f"chunk record of {length} B is too short for its header")
    start, end, usize, crc, clen = _CHUNK_FIXED.unpack_from(buf, body)
    if clen > 8:
        raise _Bad(f"chunk compression name of {clen} B")
    p = body + _CHUNK_FIXED.size
    try:
        compression = bytes(buf[p:p + clen]).decode("ascii")
    except UnicodeDecodeError:
        raise _Bad("chunk compression name is not text") from None
    if compression not in _COMPRESSIONS:
        raise _Bad(f"unknown chunk compression {compression!r}")
    p += clen
    (dlen,) = struct.unpack_from("<Q", buf, p)
    p += 8
    if p + dlen != body + length:
        raise _Bad(f"chunk record length {length} disagrees with its data length {dlen}")
    if usize > MAX_CHUNK_BYTES:
        raise _Bad(f"chunk claims {usize} B uncompressed")
    return dict(start=start, end=end, usize=usize, crc=crc, compression=compression,
                data_start=p, data_end=p + dlen, record_end=body + length)


def _decompress(buf: Buffer, h: dict[str, Any]) -> bytes:
    """The chunk's records, decompressed and CRC-checked, else raise _Bad with the cause."""
    data = buf[h["data_start"]:h["data_end"]]
    comp = h["compression"]
    try:
        if comp == "zstd":
            # streamed and bounded: a damaged frame header cannot make it allocate its claim
            reader = zstandard.ZstdDecompressor().stream_reader(BytesIO(bytes(data)))
            parts, want = [], h["usize"] + 1
            while want > 0:
                part = reader.read(want)
                if not part:
                    break
                parts.append(part)
                want -= len(part)
            out = b"".join(parts)
        elif comp == "lz4":
            if _lz4 is None:
                raise _Bad("lz4 chunk, but the lz4 package is not installed")
            out = _lz4.decompress(bytes(data))
        else:
            out = bytes(data)
    except _Bad:
        raise
    except Exception as exc:
        raise _Bad(f"bad {comp} frame ({exc})") from None
    if len(out) != h["usize"]:
        raise _Bad(f"decompressed to {len(out)} B, the chunk header says {h['usize']} B")
    if h["crc"] != 0 and zlib.crc32(out) != h["crc"]:
        raise _Bad(f"CRC mismatch (stored {h['crc']:#010x}, computed {zlib.crc32(out):#010x})")
    return out


def _chunk_records(data: bytes, index: dict[int, list[tuple[int, int]]] | None = None) -> list[McapRecord]:
    """Schema, Channel and Message records of a decompressed chunk; raise _Bad on any flaw.

    ``index``, if given, gets channel id -> [(log_time, offset)] of the messages, as the
    chunk's MessageIndex records should list them."""
    records: list[McapRecord] = []
    pos, n = 0, len(data)
    while pos < n:
        if pos + 9 > n:
            raise _Bad("record header cut off inside the chunk")
        opcode, length = _HEAD.unpack_from(data, pos)
        if pos + 9 + length > n:
            raise _Bad("record inside the chunk runs past the chunk's end")
        if opcode in (Opcode.SCHEMA, Opcode.CHANNEL, Opcode.MESSAGE):
            record = _parse(data[pos + 9:pos + 9 + length], opcode, length)
            records.append(record)
            if index is not None and isinstance(record, Message):  # the MESSAGE opcode's record
                index.setdefault(record.channel_id, []).append((record.log_time, pos))
        pos += 9 + length
    return records


def _check_chunk(buf: Buffer, pos: int, size: int) -> tuple[dict[str, Any], list[McapRecord]]:
    """(header, records) of a fully valid chunk at ``pos``, else raise _Bad."""
    h = _chunk_header(buf, pos, size)
    return h, _chunk_records(_decompress(buf, h))


def _header_at(buf: Buffer, pos: int, size: int) -> Header | None:
    """The Header record at ``pos`` if one parses there, else None."""
    if pos + 9 > size or buf[pos] != Opcode.HEADER:
        return None
    _, length = _HEAD.unpack_from(buf, pos)
    if pos + 9 + length > size:
        return None
    try:
        record = _parse(bytes(buf[pos + 9:pos + 9 + length]), Opcode.HEADER, length)
    except _Bad:
        return None
    return record if isinstance(record, Header) else None


def _file_start(buf: Buffer, pos: int, stop: int, size: int) -> int:
    """Offset of the first MCAP magic followed by a Header record in ``(pos, stop)`` (or ``stop``):
    the start of another MCAP file written after (or into) this one."""
    p = pos
    while True:
        p = buf.find(MCAP_MAGIC, p + 1, stop)
        if p < 0:
            return stop
        if _header_at(buf, p + len(MCAP_MAGIC), size) is not None:
            return p


def _resync(buf: Buffer, pos: int, size: int) -> int:
    """Offset of the next plausible, valid chunk record after ``pos``, or of the next MCAP
    file's opening magic if that comes first (or ``size``)."""
    chunk = bytes([Opcode.CHUNK])
    p = pos
    while True:
        p = buf.find(chunk, p + 1)
        if p < 0:
            return _file_start(buf, pos, size, size)
        try:
            _chunk_header(buf, p, size)
            _check_chunk(buf, p, size)
            return _file_start(buf, pos, p, size)
        except _Bad:
            continue


def opcode_at(buf: Buffer, pos: int, size: int) -> int | None:
    return buf[pos] if pos < size else None


def _open(path: Path) -> mmap.mmap:
    from .reader import RecordingError

    if not path.exists():
        raise RecordingError(f"{path}: no such file")
    if path.is_dir():
        raise RecordingError(f"{path}: a directory, not an MCAP file")
    try:
        with open(path, "rb") as f:
            head = f.read(len(MCAP_MAGIC))
            if head != MCAP_MAGIC:
                what = "it is empty" if not head else "it does not start with the MCAP magic bytes"
                raise RecordingError(f"{path}: not an MCAP file ({what}); give a .mcap recording (crankpress import "
                                     "brings other formats in)")
            return mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ)
    except OSError as exc:
        raise RecordingError(f"{path}: cannot be read ({exc.strerror or exc})") from exc


def _check_summary(buf: Buffer, res: ScanResult, part: FilePart) -> None:
    """Validate the part's summary CRC; a mismatch is damage of its summary section."""
    f = part.footer
    if f is None or f.summary_start == 0:
        return
    footer_pos = part.footer_pos
    summary_start = part.start + f.summary_start
    if not (part.start < summary_start <= footer_pos) or f.summary_crc == 0:
        return
    crc = zlib.crc32(buf[summary_start:footer_pos + 9 + 16])
    if crc != f.summary_crc:
        part.complete = False
        res.damage.append(Damage(summary_start, footer_pos + 29 + len(MCAP_MAGIC),
                                 f"summary CRC mismatch (stored {f.summary_crc:#010x}, computed {crc:#010x})"))


def scan(path: str | Path) -> ScanResult:
    """Walk ``path`` record by record; see the module docstring. Raises RecordingError only
    for a file that is not MCAP at all (or missing)."""
    path = Path(path)
    buf = _open(path)
    res = ScanResult(path=path, size=len(buf))
    try:
        _walk(buf, res)
    finally:
        buf.close()
    return res


def _new_part(res: ScanResult, start: int) -> FilePart:
    part = FilePart(len(res.parts), start)
    res.parts.append(part)
    return part


def _walk(buf: Buffer, res: ScanResult) -> None:
    size = res.size
    pos = len(MCAP_MAGIC)
    part = res.parts[0]
    last_index = None  # message offsets of the kept chunk just before, for its MessageIndexes
    while pos < size:
        if last_index is not None and opcode_at(buf, pos, size) != Opcode.MESSAGE_INDEX:
            last_index = None
        if buf[pos:pos + len(MCAP_MAGIC)] == MCAP_MAGIC:  # another MCAP file begins (0x89 is no opcode)
            part = _new_part(res, pos)
            pos += len(MCAP_MAGIC)
            continue
        try:
            if pos + 9 > size:
                raise _Bad(f"record header cut off ({size - pos} B left): truncated")
            opcode, length = _HEAD.unpack_from(buf, pos)
            if opcode == Opcode.CHUNK:
                h = _chunk_header(buf, pos, size)
            elif pos + 9 + length > size:
                raise _Bad(f"record (opcode {opcode:#04x}) of {length} B runs past the end of the file: truncated")
        except _Bad as exc:
            nxt = _resync(buf, pos, size)
            res.damage.append(Damage(pos, nxt, str(exc)))
            pos = nxt
            continue
        end = pos + 9 + length
        if opcode == Opcode.CHUNK:
            base = dict(offset=pos, end=end, compression=h["compression"], uncompressed_size=h["usize"],
                        message_start_time=h["start"], message_end_time=h["end"])
            try:
                index: dict = {}
                records = _chunk_records(_decompress(buf, h), index)
            except _Bad as exc:
                res.chunks.append(ChunkReport(kept=False, reason=str(exc), **base))
                # a chunk cut off by another file written after it: go on at that file's start
                nxt = _file_start(buf, pos, end, size)
                res.damage.append(Damage(pos, nxt, f"chunk dropped: {exc}"))
                pos = nxt
                continue
            msgs = [r for r in records if isinstance(r, Message)]
            note = ""
            if msgs:
                lo, hi = min(m.log_time for m in msgs), max(m.log_time for m in msgs)
                if (lo, hi) != (h["start"], h["end"]):
                    note = (f"header times {h['start']}..{h['end']} disagree with its messages' "
                            f"{lo}..{hi} (header damaged; messages intact)")
                    res.damage.append(Damage(pos, pos + 9 + 16, note))
            for r in records:
                if isinstance(r, Schema):
                    part.schemas.setdefault(r.id, r)
                elif isinstance(r, Channel):
                    part.channels.setdefault(r.id, r)
            seqs: dict[int, tuple[int, int]] = {}
            for m in msgs:
                lo_hi = seqs.get(m.channel_id)
                seqs[m.channel_id] = (m.sequence, m.sequence) if lo_hi is None else (
                    min(lo_hi[0], m.sequence), max(lo_hi[1], m.sequence))
            res.chunks.append(ChunkReport(kept=True, reason=note, messages=len(msgs), crc=h["crc"],
                                          sequences=tuple((c, a, b) for c, (a, b) in sorted(seqs.items())), **base))
            last_index = index
            pos = end
            continue
        try:
            if opcode not in _READERS and opcode not in (Opcode.MESSAGE, Opcode.ATTACHMENT):
                raise _Bad(f"unknown record opcode {opcode:#04x}")
            record = _parse(buf[pos + 9:end], opcode, length)
            if isinstance(record, Footer) and buf[end:end + len(MCAP_MAGIC)] != MCAP_MAGIC:
                raise _Bad("footer not followed by the closing magic")
            if isinstance(record, MessageIndex) and last_index is not None and (
                    sorted(record.records) != sorted(last_index.get(record.channel_id, []))):
                # the chunk itself is intact (its CRC validated); only this index is wrong
                res.damage.append(Damage(pos, end, f"message index of channel {record.channel_id} "
                                                   "disagrees with the chunk before it"))
                pos = end
                continue
            if isinstance(record, DataEnd) and record.data_section_crc != 0:
                crc = 0
                for at in range(part.start, pos, 1 << 24):  # in pieces: memory stays bounded
                    crc = zlib.crc32(buf[at:min(at + (1 << 24), pos)], crc)
                if crc != record.data_section_crc:
                    res.damage.append(Damage(part.start, pos, (
                        f"data section CRC mismatch (stored {record.data_section_crc:#010x}, computed {crc:#010x})")))
        except _Bad as exc:
            nxt = _resync(buf, pos, size)
            res.damage.append(Damage(pos, nxt, str(exc)))
            pos = nxt
            continue
        if isinstance(record, Header):
            if part.header is not None:  # a second Header whose opening magic is lost: another file
                part = _new_part(res, pos)
            part.header = record
        elif isinstance(record, Metadata):
            res.metadata.append((pos, record))
        elif isinstance(record, Attachment):
            res.attachments.append((pos, record))
        elif isinstance(record, Message):
            res.loose_messages.append((pos, record))
        elif isinstance(record, Schema):
            part.summary_schemas.setdefault(record.id, record)
        elif isinstance(record, Channel):
            part.summary_channels.setdefault(record.id, record)
        elif isinstance(record, ChunkIndex):
            part.chunk_indexes.append(record)
        elif isinstance(record, MetadataIndex):
            part.metadata_indexes.append(record)
        elif isinstance(record, Footer):
            part.footer, part.footer_pos, part.complete = record, pos, True
            pos = end + len(MCAP_MAGIC)  # past the closing magic: the end, or another file
            continue
        pos = end
    last = res.parts[-1]
    if last.footer is None and not (res.damage and res.damage[-1].end == size):
        res.damage.append(Damage(size, size, ("the file ends here, without the summary and footer that a finished "
                                             "recording ends with: cut off")))
    for part in res.parts:
        _check_summary(buf, res, part)
        _check_indexed_chunks(res, part)
        _indexed_metadata(buf, res, part)
    res.chunks.sort(key=lambda c: c.offset)
    res.metadata.sort(key=lambda m: m[0])


def _indexed_metadata(buf: Buffer, res: ScanResult, part: FilePart) -> None:
    """Metadata records lost to damage in the walk but listed by an intact summary."""
    found = {off for off, _ in res.metadata}
    for mi in part.metadata_indexes:
        off = part.start + mi.offset
        if off in found or not any(d.start <= off < d.end for d in res.damage):
            continue
        if off + 9 > res.size or off + mi.length > res.size:
            continue
        opcode, length = _HEAD.unpack_from(buf, off)
        if opcode != Opcode.METADATA or 9 + length != mi.length:
            continue
        try:
            record = _parse(buf[off + 9:off + mi.length], opcode, length)
        except _Bad:
            continue
        if isinstance(record, Metadata) and record.name == mi.name:  # a METADATA opcode's record
            res.metadata.append((off, record))


def _check_indexed_chunks(res: ScanResult, part: FilePart) -> None:
    """Chunks the part's summary lists that the scan did not find as chunks are reported dropped."""
    found = {c.offset for c in res.chunks}
    for ci in part.chunk_indexes:
        offset = part.start + ci.chunk_start_offset
        if offset in found:
            continue
        hit = next((d for d in res.damage if d.start <= offset < d.end), None)
        if hit is None:
            continue
        res.chunks.append(ChunkReport(
            offset=offset, end=offset + ci.chunk_length, kept=False,
            reason=f"in a damaged range ({hit.reason})", compression=ci.compression,
            message_start_time=ci.message_start_time, message_end_time=ci.message_end_time,
            uncompressed_size=ci.uncompressed_size))


def iter_chunk_records(res: ScanResult, chunk: ChunkReport) -> Iterator[McapRecord]:
    """The Schema, Channel and Message records of a kept chunk, read again from the file."""
    with open(res.path, "rb") as f:
        f.seek(chunk.offset)
        buf = f.read(chunk.end - chunk.offset)
    h = _chunk_header(buf, 0, len(buf))
    yield from _chunk_records(_decompress(buf, h))
