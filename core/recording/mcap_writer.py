"""A chunked MCAP writer with a selectable zstd level, built on mcap's public records.

mcap's ``Writer`` compresses every chunk with ``zstandard.compress`` (zstd level 3) and
has no option to change that. At the paper's full acquisition rate (8 x 2.5 MS/s int16 =
40 MB/s) level 3 alone costs a third of a core, so the recorder uses level 1 (about 35 %
faster, files about 12 % larger).

:class:`LevelledWriter` is a small writer of its own rather than a subclass: it uses only
mcap's public API (the record classes of ``mcap.records``, which serialise themselves,
``mcap.data_stream.RecordBuilder``, ``mcap.opcode.Opcode`` and the option enums of
``mcap.writer``), so a change of mcap's private internals cannot silently break it; the
Message record, written once per message, is packed here by the MCAP specification (one
``struct`` call before the data) rather than field by field. It
takes the same calls and options as ``mcap.writer.Writer`` and lays the file out the
same way, record for record:

* magic, Header;
* in the data section, in call order: Metadata and Attachment records (written at once),
  and Chunks holding the Schema, Channel and Message records. A chunk is closed when its
  records pass ``chunk_size`` bytes, by :meth:`LevelledWriter.flush` and by
  :meth:`LevelledWriter.finish`; each chunk is followed by its MessageIndex records (one
  per channel, in order of the channel's first message in the chunk). A chunk without
  messages is not written: its schemas and channels move on to the next chunk;
* DataEnd;
* the summary: Schemas, Channels, Statistics, ChunkIndexes, AttachmentIndexes,
  MetadataIndexes (each group also when empty), then one SummaryOffset per group;
* Footer, magic.

With ``zstd_level=3`` the output is byte-identical to ``mcap.writer.Writer``'s for the
same calls; ``tests/recording/test_mcap_writer.py`` checks that against the installed mcap, so a
change of mcap's layout fails loudly instead of going unnoticed.

Crash safety: :meth:`~LevelledWriter.flush` writes the chunk in progress and its message
indexes to the stream and flushes the stream, so a process killed afterwards leaves a
file readable (by a streaming reader) up to that chunk.
"""

from __future__ import annotations

import struct
import zlib
from collections import defaultdict
from collections.abc import Iterable
from io import BufferedWriter, RawIOBase
from typing import IO, Any

import zstandard
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    MessageIndex,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)
from mcap.writer import LIBRARY_IDENTIFIER, CompressionType, IndexType

#: The 8 bytes that open and close every MCAP file (MCAP specification, "Magic").
MCAP_MAGIC = b"\x89MCAP0\r\n"


#: A Message record's opcode, length and fixed fields (MCAP specification, "Message"), before its data.
_MESSAGE_HEAD = struct.Struct("<BQHIQQ")


def _write_message(records: RecordBuilder, channel_id: int, log_time: int, data: bytes, publish_time: int,
                   sequence: int) -> None:
    """A Message record into ``records``: the bytes ``mcap.records.Message.write`` gives, in two writes."""
    records.write(_MESSAGE_HEAD.pack(Opcode.MESSAGE, _MESSAGE_HEAD.size - 9 + len(data), channel_id, sequence,
                                     log_time, publish_time))
    records.write(data)


class _OpenChunk:
    """The chunk in progress: its serialised records and per-channel message indexes."""

    __slots__ = ("records", "message_indexes", "message_start_time", "message_end_time", "num_messages")

    def __init__(self) -> None:
        self.records = RecordBuilder()
        self.reset()

    def reset(self) -> None:
        self.records.end()  # drops what was buffered
        self.message_indexes: dict[int, MessageIndex] = {}
        self.message_start_time = 0
        self.message_end_time = 0
        self.num_messages = 0

    @property
    def size(self) -> int:
        """Bytes of uncompressed records buffered so far."""
        return self.records.count

    def add_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int, sequence: int) -> None:
        t = log_time
        if self.num_messages == 0:
            self.message_start_time = t
        elif t < self.message_start_time:
            self.message_start_time = t
        if t > self.message_end_time:
            self.message_end_time = t
        index = self.message_indexes.get(channel_id)
        if index is None:
            index = self.message_indexes[channel_id] = MessageIndex(channel_id=channel_id, records=[])
        index.records.append((t, self.records.count))
        self.num_messages += 1
        _write_message(self.records, channel_id, log_time, data, publish_time, sequence)


class LevelledWriter:
    """Chunked MCAP writer whose zstd chunks are compressed at ``zstd_level``.

    Same calls and options as ``mcap.writer.Writer`` (``start``, ``register_schema``,
    ``register_channel``, ``add_message``, ``add_metadata``, ``add_attachment``,
    ``flush``, ``finish``); only zstd chunk compression is offered.

    Parameters
    ----------
    output : str or binary stream
        A file name (opened here, closed by :meth:`finish`) or a writable binary stream
        with ``tell()`` (not closed by :meth:`finish`).
    zstd_level : int
        zstd level of the chunks. 3 is mcap's own (and gives ``mcap.writer.Writer``'s bytes).
    chunk_size : int
        A chunk is closed once its uncompressed records exceed this many bytes.
    compression : mcap.writer.CompressionType
        Must be ``ZSTD``.
    index_types, repeat_channels, repeat_schemas, use_chunking, use_statistics,
    use_summary_offsets, enable_crcs, enable_data_crcs
        As for ``mcap.writer.Writer``.
    """

    def __init__(
        self,
        output: str | IO[bytes],
        *,
        zstd_level: int = 1,
        chunk_size: int = 1024 * 1024,
        compression: CompressionType = CompressionType.ZSTD,
        index_types: IndexType = IndexType.ALL,
        repeat_channels: bool = True,
        repeat_schemas: bool = True,
        use_chunking: bool = True,
        use_statistics: bool = True,
        use_summary_offsets: bool = True,
        enable_crcs: bool = True,
        enable_data_crcs: bool = False,
    ) -> None:
        if compression != CompressionType.ZSTD:
            raise ValueError("LevelledWriter only writes zstd chunks")
        self._should_close = False
        self._wrapped = False
        self._stream: IO[bytes]
        if isinstance(output, str):
            self._stream = open(output, "wb")
            self._should_close = True
        elif isinstance(output, RawIOBase):
            self._stream = BufferedWriter(output)
            self._wrapped = True
        else:
            self._stream = output
        self.zstd_level = zstd_level
        self._zstd = zstandard.ZstdCompressor(level=zstd_level)
        self._records = RecordBuilder()  # records waiting to be written to the stream
        self._chunk: _OpenChunk | None = _OpenChunk() if use_chunking else None
        self._chunk_size = chunk_size
        self._index_types = index_types
        self._repeat_channels = repeat_channels
        self._repeat_schemas = repeat_schemas
        self._use_statistics = use_statistics
        self._use_summary_offsets = use_summary_offsets
        self._enable_crcs = enable_crcs
        self._enable_data_crcs = enable_data_crcs
        self._data_section_crc = 0
        self._schemas: dict[int, Schema] = {}
        self._channels: dict[int, Channel] = {}
        self._chunk_indexes: list[ChunkIndex] = []
        self._attachment_indexes: list[AttachmentIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._statistics = Statistics(
            attachment_count=0,
            channel_count=0,
            channel_message_counts=defaultdict(int),
            chunk_count=0,
            message_count=0,
            metadata_count=0,
            message_start_time=0,
            message_end_time=0,
            schema_count=0,
        )

    # -- data section ------------------------------------------------------------------

    def start(self, profile: str = "", library: str = LIBRARY_IDENTIFIER) -> None:
        """Write the magic and the Header record."""
        self._stream.write(MCAP_MAGIC)
        if self._enable_data_crcs:
            self._data_section_crc = zlib.crc32(MCAP_MAGIC, self._data_section_crc)
        Header(profile=profile, library=library).write(self._records)
        self._write_pending()

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        """Add a schema (into the chunk in progress); returns its id (1, 2, ...)."""
        schema_id = len(self._schemas) + 1
        schema = Schema(id=schema_id, data=data, encoding=encoding, name=name)
        self._schemas[schema_id] = schema
        self._statistics.schema_count += 1
        self._write_definition(schema)
        return schema_id

    def register_channel(
        self, topic: str, message_encoding: str, schema_id: int, metadata: dict | None = None
    ) -> int:
        """Add a channel (into the chunk in progress); returns its id (1, 2, ...)."""
        channel_id = len(self._channels) + 1
        channel = Channel(
            id=channel_id,
            topic=topic,
            message_encoding=message_encoding,
            schema_id=schema_id,
            metadata=dict(metadata or {}),
        )
        self._channels[channel_id] = channel
        self._statistics.channel_count += 1
        self._write_definition(channel)
        return channel_id

    def add_message(
        self, channel_id: int, log_time: int, data: bytes, publish_time: int, sequence: int = 0
    ) -> None:
        """Add a message to the chunk in progress (closing it past ``chunk_size``)."""
        stats = self._statistics
        if stats.message_count == 0 or log_time < stats.message_start_time:
            stats.message_start_time = log_time
        if log_time > stats.message_end_time:
            stats.message_end_time = log_time
        stats.channel_message_counts[channel_id] += 1
        stats.message_count += 1
        if self._chunk is not None:
            self._chunk.add_message(channel_id, log_time, data, publish_time, sequence)
            self._maybe_finish_chunk()
        else:
            _write_message(self._records, channel_id, log_time, data, publish_time, sequence)
            self._write_pending()

    def add_metadata(self, name: str, data: dict) -> None:
        """Write a Metadata record now (outside any chunk)."""
        self._write_pending()
        offset = self._stream.tell()
        self._statistics.metadata_count += 1
        Metadata(name=name, metadata=data).write(self._records)
        if self._index_types & IndexType.METADATA:
            self._metadata_indexes.append(
                MetadataIndex(offset=offset, length=self._records.count, name=name)
            )
        self._write_pending()

    def add_attachment(
        self, create_time: int, log_time: int, name: str, media_type: str, data: bytes
    ) -> None:
        """Write an Attachment record now (outside any chunk)."""
        self._write_pending()
        offset = self._stream.tell()
        self._statistics.attachment_count += 1
        Attachment(
            create_time=create_time, log_time=log_time, name=name, media_type=media_type, data=data
        ).write(self._records)
        if self._index_types & IndexType.ATTACHMENT:
            self._attachment_indexes.append(
                AttachmentIndex(
                    offset=offset,
                    length=self._records.count,
                    create_time=create_time,
                    log_time=log_time,
                    data_size=len(data),
                    name=name,
                    media_type=media_type,
                )
            )
        self._write_pending()

    def flush(self) -> None:
        """Write the chunk in progress (if it has messages) and its message indexes, then
        flush the stream (no fsync). Every complete chunk is then readable after a crash."""
        self._finish_chunk()
        self._write_pending()
        self._stream.flush()

    # -- summary -----------------------------------------------------------------------

    def finish(self) -> None:
        """Close the last chunk, write DataEnd, the summary, the Footer and the magic.

        The stream is closed only if this writer opened it (``output`` was a file name);
        a buffer this writer put around an unbuffered stream is flushed.
        """
        self._finish_chunk()
        DataEnd(data_section_crc=self._data_section_crc).write(self._records)
        self._write_pending()

        summary_start = self._stream.tell()
        summary = RecordBuilder()
        offsets: list[SummaryOffset] = []

        def group(opcode: Opcode, records: Iterable[Any]) -> None:
            start = summary.count
            for record in records:
                record.write(summary)
            offsets.append(
                SummaryOffset(
                    group_opcode=opcode,
                    group_start=summary_start + start,
                    group_length=summary.count - start,
                )
            )

        if self._repeat_schemas:
            group(Opcode.SCHEMA, self._schemas.values())
        if self._repeat_channels:
            group(Opcode.CHANNEL, self._channels.values())
        if self._use_statistics:
            group(Opcode.STATISTICS, [self._statistics])
        if self._index_types & IndexType.CHUNK:
            group(Opcode.CHUNK_INDEX, self._chunk_indexes)
        if self._index_types & IndexType.ATTACHMENT:
            group(Opcode.ATTACHMENT_INDEX, self._attachment_indexes)
        if self._index_types & IndexType.METADATA:
            group(Opcode.METADATA_INDEX, self._metadata_indexes)

        summary_offset_start = 0
        if self._use_summary_offsets:
            summary_offset_start = summary_start + summary.count
            for offset in offsets:
                offset.write(summary)

        summary_data = summary.end()
        footer_summary_start = summary_start if summary_data else 0
        summary_crc = 0
        if self._enable_crcs:
            # the summary CRC covers the summary and the Footer up to its own crc field
            summary_crc = zlib.crc32(summary_data)
            summary_crc = zlib.crc32(
                struct.pack("<BQQQ", Opcode.FOOTER, 8 + 8 + 4, footer_summary_start, summary_offset_start),
                summary_crc,
            )
        self._stream.write(summary_data)
        Footer(
            summary_start=footer_summary_start,
            summary_offset_start=summary_offset_start,
            summary_crc=summary_crc,
        ).write(self._records)
        self._write_pending()
        self._stream.write(MCAP_MAGIC)
        if self._should_close:
            self._stream.close()
        elif self._wrapped:
            self._stream.flush()  # our own buffer around a raw stream (mcap's Writer leaves it)

    # -- internals ---------------------------------------------------------------------

    def _write_pending(self) -> None:
        """Hand the buffered records to the stream (data-section CRC kept up to date)."""
        data = self._records.end()
        if self._enable_data_crcs:
            self._data_section_crc = zlib.crc32(data, self._data_section_crc)
        self._stream.write(data)

    def _write_definition(self, record: Schema | Channel) -> None:
        """A Schema or Channel record into the chunk in progress (outside chunks: straight out)."""
        if self._chunk is not None:
            record.write(self._chunk.records)
            self._maybe_finish_chunk()
        else:
            record.write(self._records)

    def _maybe_finish_chunk(self) -> None:
        if self._chunk is not None and self._chunk.size > self._chunk_size:
            self._finish_chunk()

    def _finish_chunk(self) -> None:
        """Compress the chunk in progress and write it, followed by its message indexes."""
        chunk = self._chunk
        if chunk is None or chunk.num_messages == 0:
            return
        self._statistics.chunk_count += 1
        chunk_data = chunk.records.end()
        compressed = self._zstd.compress(chunk_data)
        record = Chunk(
            compression="zstd",
            data=compressed,
            message_start_time=chunk.message_start_time,
            message_end_time=chunk.message_end_time,
            uncompressed_crc=zlib.crc32(chunk_data) if self._enable_crcs else 0,
            uncompressed_size=len(chunk_data),
        )
        self._write_pending()
        chunk_start_offset = self._stream.tell()
        record.write(self._records)
        index = ChunkIndex(
            message_start_time=record.message_start_time,
            message_end_time=record.message_end_time,
            chunk_start_offset=chunk_start_offset,
            chunk_length=self._records.count,
            message_index_offsets={},
            message_index_length=0,
            compression="zstd",
            compressed_size=len(compressed),
            uncompressed_size=record.uncompressed_size,
        )
        self._write_pending()
        message_index_start = self._stream.tell()
        if self._index_types & IndexType.MESSAGE:
            for channel_id, message_index in chunk.message_indexes.items():
                index.message_index_offsets[channel_id] = message_index_start + self._records.count
                message_index.write(self._records)
        index.message_index_length = self._records.count
        self._write_pending()
        self._chunk_indexes.append(index)
        chunk.reset()
