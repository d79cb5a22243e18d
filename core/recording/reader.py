"""Read crankpress recordings (MCAP) back into typed blocks.

:func:`open_recording` checks that a file is a complete crankpress recording of a format
version this release reads, and says what to do when it is not (not MCAP, another
tool's MCAP, cut off by a crash, newer format).

Messages are decoded with the schema the file embeds (:func:`crankpress.recording.codec.decoder_for_schema`),
so files written with fewer or more fields than this release knows still read. Reading
some topics of a complete file goes through its summary's chunk index and opens only the
chunks that hold them; a file without a usable summary (cut off) is read as a stream.
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO, Literal

from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import (
    Attachment,
    Channel,
    Chunk,
    ChunkIndex,
    Footer,
    Header,
    McapRecord,
    Message,
    MessageIndex,
    Metadata,
    Schema,
)
from mcap.stream_reader import StreamReader, breakup_chunk, get_chunk_data_stream
from mcap.summary import Summary
from zstandard import ZstdError

from .. import FORMAT_VERSION
from ..documents import loads_json
from ..wording import shell_word
from . import codec
from .recorder import ROOT_METADATA, SECTION_PREFIX
from .schema import PACKAGE

MCAP_MAGIC = b"\x89MCAP0\r\n"
#: A :class:`Recording` keeps the last chunk it decompressed when it is at most this large, bytes.
KEPT_CHUNK_BYTES = 8 * 1024 * 1024

#: What the mcap reader raises on a damaged file (bad lengths, CRCs, zstd frames, cut-off records).
_DAMAGE = (McapError, EOFError, ValueError, OSError, OverflowError, struct.error, ZstdError)


class RecordingError(ValueError):
    """A file cannot be read as a crankpress recording; the message names file and cause."""


class IncompleteRecordingError(RecordingError):
    """The file was cut off (crash, kill, power loss) before its summary was written."""


@dataclass(frozen=True)
class TopicInfo:
    """One topic of a recording."""

    topic: str
    message: str
    count: int


class Recording:
    """A crankpress recording opened for reading.

    Use :func:`open_recording`. ``metadata`` maps section name to its parsed JSON value;
    ``format_version`` is the version the file was written with.
    """

    def __init__(self, path: Path, metadata: dict[str, Any], root: dict[str, str], complete: bool, *,
                 summary: Summary | None = None) -> None:
        self.path = path
        self.metadata = metadata
        self.root = root
        self.format_version = int(root.get("format_version", "0"))
        self.complete = complete
        self._summary: Summary | Literal[False] | None = None  # read on first use; False: none usable
        self._file_summary: Summary | BaseException | None = summary  # the footer's summary, read once
        self._last_chunk: tuple[int, bytes] | None = None  # (offset, decompressed data) of the last chunk read

    # -- records --------------------------------------------------------------
    def _records(self) -> Iterator[McapRecord]:
        """Every record in file order, stopping cleanly at a cut-off tail."""
        with open(self.path, "rb") as f:
            reader = StreamReader(f, validate_crcs=True)
            try:
                yield from reader.records
            except _DAMAGE as exc:
                if self.complete:
                    raise RecordingError(f"{self.path}: damaged at byte {f.tell()}: {exc}") from exc

    def iter_messages(self, topics: Iterable[str] | None = None, *,
                      indexed: bool = True) -> Iterator[tuple[str, int, object]]:
        """Yield ``(topic, log_time_ns, block)`` for every message (of ``topics``), in file order.

        With ``topics`` given and a complete file, only the chunks that the summary's chunk
        index lists for them are read (``indexed=False``: every record, as for a cut-off
        file); the messages are the same, in the same order.
        """
        wanted = set(topics) if topics is not None else None
        summary = self._index() if wanted is not None and indexed else None
        if summary is None or wanted is None:  # summary is None without topics
            yield from self._streamed(wanted)
        else:
            yield from self._indexed(summary, wanted)

    def _streamed(self, wanted: set[str] | None) -> Iterator[tuple[str, int, object]]:
        channels = _Channels(self.path)
        for record in self._records():
            if isinstance(record, Schema):
                channels.schemas[record.id] = record
            elif isinstance(record, Channel):
                channels.add(record)
            elif isinstance(record, Message):
                decoded = channels.decode(record, wanted)
                if decoded is not None:
                    yield decoded

    def _read_summary(self) -> Summary | None:
        """The summary section of a complete file (None without one), read from the file once.

        Raises
        ------
        Exception
            What the mcap reader raises on a damaged summary (every call).
        """
        if self._file_summary is None:
            try:
                with open(self.path, "rb") as f:
                    self._file_summary = make_reader(f).get_summary()
            except _DAMAGE as exc:
                self._file_summary = exc
        if isinstance(self._file_summary, BaseException):
            raise self._file_summary
        return self._file_summary

    def _index(self) -> Summary | None:
        """The summary, when the file is complete and has a chunk index (else None)."""
        if not self.complete:
            return None
        if self._summary is None:
            try:
                summary = self._read_summary()
            except _DAMAGE:
                summary = None
            self._summary = summary if summary is not None and summary.chunk_indexes else False
        return self._summary or None

    def _indexed(self, summary: Summary, wanted: set[str]) -> Iterator[tuple[str, int, object]]:
        channels = _Channels(self.path)
        channels.schemas.update(summary.schemas)
        for channel in summary.channels.values():
            channels.add(channel)
        ids = {cid for cid, ch in summary.channels.items() if ch.topic in wanted}
        with open(self.path, "rb") as f:
            for index in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
                if index.message_index_offsets and ids.isdisjoint(index.message_index_offsets):
                    continue  # the chunk holds none of the topics
                try:
                    records = _chunk_records(f, index, ids, self._chunk_data(f, index))
                except _DAMAGE as exc:
                    raise RecordingError(f"{self.path}: damaged chunk at byte {index.chunk_start_offset}: {exc}; "
                                         "see `crankpress info`") from exc
                for record in records:
                    if isinstance(record, Schema):
                        channels.schemas.setdefault(record.id, record)
                    elif isinstance(record, Channel) and record.id not in channels.channels:
                        channels.add(record)
                    elif isinstance(record, Message):
                        decoded = channels.decode(record, wanted)
                        if decoded is not None:
                            yield decoded

    def blocks(self, topic: str) -> list[object]:
        """All blocks of one topic, in order."""
        return [block for _, _, block in self.iter_messages([topic])]

    def end_blocks(self, topic: str) -> tuple[object, object] | None:
        """The first and the last block of ``topic`` (None when it has none). A complete file
        reads only the first and the last chunk that hold the topic; a cut-off one is read whole."""
        return self.end_blocks_of([topic])[topic]

    def end_blocks_of(self, topics: Iterable[str]) -> dict[str, tuple[object, object] | None]:
        """:meth:`end_blocks` of each of ``topics``, every chunk read at most once (topics recorded
        side by side share their first and last chunk)."""
        topics = list(topics)
        summary = self._index()
        if summary is None:
            every: dict[str, list] = {t: [] for t in topics}
            for topic, _, block in self.iter_messages(topics):
                every[topic].append(block)
            return {t: (b[0], b[-1]) if b else None for t, b in every.items()}
        channels = _Channels(self.path)
        channels.schemas.update(summary.schemas)
        for channel in summary.channels.values():
            channels.add(channel)
        data: dict[int, bytes | None] = {}  # decompressed chunks, by their offset
        ends: dict[str, tuple[object, object] | None] = {}
        with open(self.path, "rb") as f:
            for topic in topics:
                ids = {cid for cid, ch in summary.channels.items() if ch.topic == topic}
                chunks = sorted((c for c in summary.chunk_indexes if not c.message_index_offsets
                                 or not ids.isdisjoint(c.message_index_offsets)), key=lambda c: c.chunk_start_offset)
                found: list[object] = []
                for index in (chunks[:1] + chunks[-1:]) if len(chunks) > 1 else chunks:
                    try:
                        if index.chunk_start_offset not in data:
                            data[index.chunk_start_offset] = self._chunk_data(f, index)
                        records = _chunk_records(f, index, ids, data[index.chunk_start_offset])
                    except _DAMAGE as exc:
                        raise RecordingError(f"{self.path}: damaged chunk at byte {index.chunk_start_offset}: "
                                             f"{exc}; see `crankpress info`") from exc
                    messages = [r for r in records if isinstance(r, Message) and r.channel_id in ids]
                    decoded = [channels.decode(r, {topic}) for r in messages[:1] + messages[1:][-1:]]
                    found += [d[2] for d in decoded if d is not None]
                ends[topic] = (found[0], found[-1]) if found else None
        return ends

    def attachments(self) -> dict[str, tuple[str, bytes]]:
        """Attachment name -> (media type, bytes)."""
        if self.complete:
            with open(self.path, "rb") as f:
                return {
                    a.name: (a.media_type, bytes(a.data)) for a in make_reader(f).iter_attachments()
                }
        return {
            r.name: (r.media_type, bytes(r.data))
            for r in self._records()
            if isinstance(r, Attachment)
        }

    def topics(self) -> list[TopicInfo]:
        """Topics with their message type and count (from the summary when complete)."""
        summary = self._read_summary() if self.complete else None
        if summary is not None:
            counts = summary.statistics.channel_message_counts if summary.statistics else {}
            return sorted(
                (
                    TopicInfo(
                        ch.topic,
                        summary.schemas[ch.schema_id].name.rsplit(".", 1)[-1],
                        counts.get(ch.id, 0),
                    )
                    for ch in summary.channels.values()
                ),
                key=lambda t: t.topic,
            )
        seen: dict[str, list] = {}  # a cut-off file (or one without a summary): count the messages
        for topic, _, block in self.iter_messages():
            entry = seen.setdefault(topic, [type(block).__name__, 0])
            entry[1] += 1
        return sorted((TopicInfo(t, m, c) for t, (m, c) in seen.items()), key=lambda t: t.topic)

    def time_range_ns(self) -> tuple[int, int]:
        """First and last message log time, ns."""
        if self.complete:
            summary = self._read_summary()
            stats = summary.statistics if summary is not None else None
            if stats is not None:
                return stats.message_start_time, stats.message_end_time
        times = [t for _, t, _ in self.iter_messages()]
        return (min(times), max(times)) if times else (0, 0)

    def _chunk_data(self, f: BinaryIO, index: ChunkIndex) -> bytes | None:
        """:func:`_chunk_data` of an indexed chunk (None for one without message indexes), the last
        one of at most :data:`KEPT_CHUNK_BYTES` kept: the info of a recording, its duration and then
        its read each open its first chunk (a short recording's only one)."""
        if not index.message_index_offsets:
            return None
        if self._last_chunk is not None and self._last_chunk[0] == index.chunk_start_offset:
            return self._last_chunk[1]
        data = _chunk_data(f, index)
        self._last_chunk = (index.chunk_start_offset, data) if len(data) <= KEPT_CHUNK_BYTES else None
        return data


_MESSAGE_HEAD = struct.Struct("<BQHIQQ")  # opcode, record length, channel, sequence, log and publish time


def _chunk_data(f: BinaryIO, index: ChunkIndex) -> bytes:
    """The decompressed data of one chunk of ``f`` (its CRC checked)."""
    f.seek(index.chunk_start_offset + 1 + 8)  # past the opcode and the length
    chunk = Chunk.read(ReadDataStream(f))
    stream, size = get_chunk_data_stream(chunk, validate_crc=True)
    return stream.read(size)


def _chunk_records(f: BinaryIO, index: ChunkIndex, ids: set[int],
                   chunk_data: bytes | None = None) -> list[McapRecord]:
    """The records of one chunk (its CRC checked) that a read of channels ``ids`` needs: through
    the chunk's message indexes only their messages, in file order; without indexes, all.
    ``chunk_data``: its data, when :func:`_chunk_data` has read it already."""
    if not index.message_index_offsets:
        f.seek(index.chunk_start_offset + 1 + 8)  # past the opcode and the length
        return breakup_chunk(Chunk.read(ReadDataStream(f)), validate_crc=True)
    wanted = [cid for cid in index.message_index_offsets if cid in ids]
    data = chunk_data if chunk_data is not None else _chunk_data(f, index)
    size = len(data)
    offsets: list[int] = []
    for cid in wanted:
        f.seek(index.message_index_offsets[cid])
        head = f.read(9)
        if len(head) != 9 or head[0] != Opcode.MESSAGE_INDEX:
            raise McapError(f"no message index of channel {cid} at byte {index.message_index_offsets[cid]}")
        entries = MessageIndex.read(ReadDataStream(f))
        if entries.channel_id != cid:
            raise McapError(f"the message index at byte {index.message_index_offsets[cid]} is of channel "
                            f"{entries.channel_id}, the chunk index says {cid}")
        offsets += [offset for _, offset in entries.records]
    records: list[McapRecord] = []
    for offset in sorted(offsets):
        opcode, length, channel_id, sequence, log_time, publish_time = _MESSAGE_HEAD.unpack_from(data, offset)
        end = offset + 9 + length
        if opcode != Opcode.MESSAGE or length < 22 or end > size:
            raise McapError(f"the message index points at byte {offset} of the chunk, which holds no message")
        records.append(Message(channel_id=channel_id, sequence=sequence, log_time=log_time,
                               publish_time=publish_time, data=data[offset + 9 + 22:end]))
    return records


class _Channels:
    """The channels of one read and, built on first use, the decoder of each (from the
    schema the file embeds for it)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, tuple[str, Schema]] = {}
        self.decoders: dict[int, Callable[[bytes], object]] = {}

    def add(self, channel: Channel) -> None:
        schema = self.schemas.get(channel.schema_id)
        name = schema.name if schema is not None else ""
        if schema is None or not name.startswith(PACKAGE + "."):
            raise RecordingError(
                f"{self.path}: topic {channel.topic} has schema {name!r}, which is not a crankpress message"
            )
        self.channels[channel.id] = (channel.topic, schema)

    def decode(self, record: Message, wanted: set[str] | None) -> tuple[str, int, object] | None:
        """``(topic, log time, block)`` of a message, None when its topic is not wanted."""
        known = self.channels.get(record.channel_id)
        if known is None:
            raise RecordingError(f"{self.path}: message {record.sequence} (log time {record.log_time} ns) "
                                 f"names channel {record.channel_id}, which no record before it defines; "
                                 "the file is damaged: try `crankpress recover`")
        topic, schema = known
        if wanted is not None and topic not in wanted:
            return None
        decoder = self.decoders.get(record.channel_id)
        if decoder is None:
            try:
                decoder = codec.decoder_for_schema(schema.name, bytes(schema.data))
            except codec.CodecError as exc:
                raise RecordingError(f"{self.path}: topic {topic}: {exc}") from exc
            self.decoders[record.channel_id] = decoder
        try:
            block = decoder(record.data)
        except Exception as exc:
            raise RecordingError(
                f"{self.path}: message {record.sequence} on {topic} "
                f"(log time {record.log_time} ns) cannot be decoded: {exc}"
            ) from exc
        return topic, record.log_time, block


def _scan_head(path: Path) -> tuple[dict[str, Any], dict[str, str], bool, str]:
    """Read metadata records from the start; tell whether a footer ends the file."""
    with open(path, "rb") as f:
        head = f.read(len(MCAP_MAGIC))
        if not head:
            raise RecordingError(f"{path}: is empty (0 bytes); give a .mcap recording (copy the file again if it "
                                 "was copied or transferred)")
        if head != MCAP_MAGIC:
            raise RecordingError(
                f"{path}: not an MCAP file (it does not start with the MCAP magic bytes); give a .mcap recording "
                "(crankpress import brings other formats in)"
            )
        f.seek(0, 2)
        size = f.tell()
        f.seek(max(size - len(MCAP_MAGIC), 0))
        complete = size > 2 * len(MCAP_MAGIC) and f.read() == MCAP_MAGIC
        f.seek(0)
        metadata: dict[str, Any] = {}
        root: dict[str, str] | None = None
        profile = ""
        reader = StreamReader(f, emit_chunks=True)  # the head ends at the first chunk: not decompressed
        try:
            for record in reader.records:
                if isinstance(record, Header):
                    profile = record.profile
                elif isinstance(record, Metadata):
                    if record.name == ROOT_METADATA:
                        root = dict(record.metadata)
                    elif record.name.startswith(SECTION_PREFIX):
                        section = record.name[len(SECTION_PREFIX) :]
                        if "json" not in record.metadata:
                            raise RecordingError(
                                f"{path}: metadata record {record.name!r} has no 'json' entry "
                                f"(keys {sorted(record.metadata)}); write the section's JSON under 'json', "
                                "as crankpress does"
                            )
                        try:
                            metadata[section] = loads_json(record.metadata["json"])
                        except ValueError as exc:
                            raise RecordingError(f"{path}: metadata record {record.name!r}: its 'json' entry "
                                                 f"is not JSON ({exc})") from None
                elif isinstance(record, (Chunk, Message, Channel, Footer)):
                    break
        except RecordingError:
            raise
        except _DAMAGE as exc:
            if root is None:
                raise IncompleteRecordingError(
                    f"{path}: cut off or damaged near byte {f.tell()} before any data ({exc}); record or "
                    "import it again"
                ) from exc
    if root is None:
        raise RecordingError(
            f"{path}: an MCAP file, but not a crankpress recording (profile {profile!r}, "
            f"no '{ROOT_METADATA}' metadata record); give a recording crankpress wrote (`crankpress record` "
            "or `crankpress import`)"
        )
    return metadata, root, complete, profile


def open_recording(path: str | Path, *, allow_incomplete: bool = False) -> Recording:
    """Open a crankpress recording.

    Parameters
    ----------
    path : str or Path
        The ``.mcap`` file.
    allow_incomplete : bool
        Read a file that was cut off (no summary) up to its last complete chunk instead
        of raising :class:`IncompleteRecordingError`.
    """
    path = Path(path)
    if not path.exists():
        raise RecordingError(f"{path}: no such file")
    if path.is_dir():
        raise RecordingError(f"{path}: is a directory, expected a .mcap recording")
    metadata, root, complete, _ = _scan_head(path)
    version = int(root.get("format_version", "0"))
    if version > FORMAT_VERSION:
        raise RecordingError(
            f"{path}: recording format version {version} is newer than this crankpress "
            f"reads ({FORMAT_VERSION}); upgrade crankpress"
        )
    if not complete and not allow_incomplete:
        raise IncompleteRecordingError(
            f"{path}: the recording was cut off before it was finished (no summary at the "
            f"end); run `crankpress recover {shell_word(path)} -o FIXED.mcap` to rewrite it whole"
        )
    summary = None
    if complete:
        final, summary = _final_sections(path, metadata)
        metadata.update(final)
    return Recording(path, metadata, root, complete, summary=summary)


def _final_sections(path: Path, known: dict[str, Any]) -> tuple[dict[str, Any], Summary | None]:
    """Sections written at the end of a recording (``Recorder.add_final_metadata``), found
    through the summary's metadata index; those of the head (``known``) are not read again.
    Also returns the summary."""
    found = {}
    summary = None
    try:
        with open(path, "rb") as f:
            summary = make_reader(f).get_summary()
            indexes = summary.metadata_indexes if summary is not None else []
            for index in indexes:
                section = index.name[len(SECTION_PREFIX):]
                if not index.name.startswith(SECTION_PREFIX) or section in known:
                    continue
                f.seek(index.offset)
                record = next(iter(StreamReader(f, skip_magic=True).records))
                if not isinstance(record, Metadata):
                    raise ValueError(f"the metadata index points at a {type(record).__name__} record")
                found[section] = loads_json(record.metadata["json"])
    except (McapError, EOFError, ValueError, KeyError, StopIteration, AttributeError) as exc:
        raise RecordingError(f"{path}: a metadata record at the end cannot be read ({exc}); recover the file with "
                             f"`crankpress recover {shell_word(path)} -o FIXED.mcap`") from exc
    return found, summary
