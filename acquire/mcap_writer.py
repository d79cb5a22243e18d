"""The official mcap ``Writer`` with a selectable zstd level.

mcap's writer compresses every chunk with zstd level 3. At the paper's full acquisition
rate (8 x 2.5 MS/s int16 = 40 MB/s) level 3 alone costs a third of a core, so the
recorder uses level 1 (about 35 % faster, files about 12 % larger). This subclass replaces
only the chunk-finalising step; everything else (records, indexes, summary) is mcap's own.
It relies on the writer's private attribute names, which the tests exercise.
"""

from __future__ import annotations

import zlib

import zstandard
from mcap.records import Chunk, ChunkIndex
from mcap.writer import CompressionType, IndexType, Writer


class LevelledWriter(Writer):
    """``mcap.writer.Writer`` that compresses chunks with zstd at ``zstd_level``."""

    def __init__(self, output, *, zstd_level: int = 1, **kwargs):
        kwargs.setdefault("compression", CompressionType.ZSTD)
        if kwargs["compression"] != CompressionType.ZSTD:
            raise ValueError("LevelledWriter only writes zstd chunks")
        super().__init__(output, **kwargs)
        self._zstd = zstandard.ZstdCompressor(level=zstd_level)

    def _Writer__finalize_chunk(self):  # overrides Writer.__finalize_chunk
        builder = self._Writer__chunk_builder
        if not builder or builder.num_messages == 0:
            return
        self._Writer__statistics.chunk_count += 1
        chunk_data = builder.end()
        compressed = self._zstd.compress(chunk_data)
        chunk = Chunk(
            compression="zstd",
            data=compressed,
            message_start_time=builder.message_start_time,
            message_end_time=builder.message_end_time,
            uncompressed_crc=zlib.crc32(chunk_data) if self._Writer__enable_crcs else 0,
            uncompressed_size=len(chunk_data),
        )
        records = self._Writer__record_builder
        stream = self._Writer__stream
        self._Writer__flush()
        chunk_start_offset = stream.tell()
        chunk.write(records)
        chunk_length = records.count
        index = ChunkIndex(
            message_start_time=chunk.message_start_time,
            message_end_time=chunk.message_end_time,
            chunk_start_offset=chunk_start_offset,
            chunk_length=chunk_length,
            message_index_offsets={},
            message_index_length=0,
            compression="zstd",
            compressed_size=len(compressed),
            uncompressed_size=chunk.uncompressed_size,
        )
        self._Writer__flush()
        message_index_start = stream.tell()
        if self._Writer__index_types & IndexType.MESSAGE:
            for channel_id, message_index in builder.message_indices.items():
                index.message_index_offsets[channel_id] = message_index_start + records.count
                message_index.write(records)
        index.message_index_length = records.count
        self._Writer__flush()
        self._Writer__chunk_indices.append(index)
        builder.reset()
