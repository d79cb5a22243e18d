"""MCAP recorder: writes typed blocks losslessly as they arrive.

Layout of a recording (full description in docs/recording-format.md): header, then the
metadata records and attachments (written first, so they survive a crash), then zstd
chunks holding at most ``chunk_s`` seconds of data each, then the summary. Each chunk is
flushed to the operating system as soon as it is complete, so a recorder killed at any
moment leaves a file readable up to its last complete chunk (see
:func:`crankpress.recording.recover.recover`).
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable
from pathlib import Path

import mcap

from .. import FORMAT_VERSION, __version__
from ..conventions import ns_from_s
from . import codec
from .blocks import Block
from .mcap_writer import LevelledWriter
from .output import AtomicOutput, OutputExistsError, OutputKind
from .schema import file_descriptor_set_bytes, full_name

#: MCAP header profile of crankpress recordings.
PROFILE = "crankpress"
#: Name of the metadata record that identifies a crankpress recording.
ROOT_METADATA = "crankpress"
#: Prefix of the metadata records holding JSON sections (engine, sensors, ...).
SECTION_PREFIX = "crankpress."


#: The output file exists; recordings are never overwritten unless asked.
RecordingExistsError = OutputExistsError


class Recorder:
    """Write blocks into a new MCAP recording.

    Parameters
    ----------
    path : str or Path
        Output file. It must not exist unless ``overwrite`` is true, and must not be
        one of ``inputs``. It is written through a temporary file
        (:mod:`crankpress.recording.output`) and appears when the recorder is closed.
    metadata : dict
        JSON-able sections (``{"engine": {...}, "test_point": {...}}``); each becomes a
        metadata record ``crankpress.<section>`` with the JSON text under key ``json``.
    attachments : list of (name, media_type, bytes), optional
        Tables stored whole in the file (e.g. ``encoder.json``).
    chunk_s : float
        Longest span of log time in one chunk, s; a chunk is also closed past
        ``max_chunk_bytes`` of message data.
    overwrite : bool
        Allow replacing an existing file (replaced only once the new one is complete).
    inputs : iterable of paths
        Files the recording is made from (an imported log, a raw recording); refused as ``path``.
    keep_partial_as : path, optional
        A live recording: if it fails or is interrupted (the ``with`` block ends with an
        exception, or :meth:`abort`), the file is finished and kept under this name
        (e.g. ``run.incomplete.mcap``) instead of being removed.
    zstd_level : int
        zstd compression level of the chunks (1: fast enough for 40 MB/s on one core).

    Examples
    --------
    >>> import tempfile
    >>> from crankpress.recording.reader import open_recording
    >>> from crankpress.acquire.sim.testbed import SimTestBed
    >>> tmp = tempfile.TemporaryDirectory()
    >>> path = Path(tmp.name) / "run.mcap"
    >>> source = SimTestBed(cycles=2)
    >>> with Recorder(path, metadata={"test_point": {"speed_rpm": 1000}}) as rec:
    ...     for block in source.blocks():
    ...         rec.write(block)
    >>> run = open_recording(path)
    >>> run.metadata["test_point"], [t.topic for t in run.topics() if t.topic.startswith("/raw/")]
    ({'speed_rpm': 1000}, ['/raw/adc', '/raw/encoder/deg', '/raw/encoder/rev'])
    >>> tmp.cleanup()
    """

    def __init__(
        self,
        path: str | Path,
        metadata: dict | None = None,
        attachments: list | None = None,
        *,
        chunk_s: float = 1.0,
        max_chunk_bytes: int = 64 * 1024 * 1024,
        overwrite: bool = False,
        inputs: Iterable[str | Path] = (),
        keep_partial_as: str | Path | None = None,
        zstd_level: int = 1,
    ) -> None:
        self._output = AtomicOutput(path, inputs=inputs, overwrite=overwrite, keep_partial_as=keep_partial_as,
                                    what=OutputKind.RECORDING)
        self.path = self._output.path
        try:  # from the temporary file's creation on, a failure (or Ctrl-C) removes it
            self._stream = open(self._output.begin(), "wb")
            self._writer = LevelledWriter(
                self._stream,
                chunk_size=2**62,  # chunks are closed by time and size below
                zstd_level=zstd_level,
            )
        except BaseException:
            if hasattr(self, "_stream"):
                self._stream.close()
            self._output.abort(keep=False)
            raise
        self._chunk_ns = int(chunk_s * 1e9)
        self._max_chunk_bytes = max_chunk_bytes
        self._chunk_t0: int | None = None
        self._chunk_bytes = 0
        self._schema_ids: dict[str, int] = {}
        self._channels: dict[str, tuple[int, str]] = {}
        self._sequence: dict[int, int] = {}
        self.message_count = 0
        self.bytes_written = 0
        self._closed = False
        self._final_metadata: dict = {}
        try:
            self._start(metadata, attachments)
        except BaseException:
            self._stream.close()
            self._output.abort(keep=False)
            raise

    @property
    def temp_path(self) -> Path | None:
        """The file being written (None once closed)."""
        return self._output.temp_path

    @property
    def kept_path(self) -> Path | None:
        """Where an aborted live recording was kept (None otherwise)."""
        return self._output.kept_path

    def _start(self, metadata: dict | None, attachments: list | None) -> None:
        self._writer.start(profile=PROFILE, library=f"crankpress {__version__}; mcap {mcap.__version__}")
        root = {
            "format_version": str(FORMAT_VERSION),
            "writer": f"crankpress {__version__}",
            "sections": ",".join(sorted((metadata or {}).keys())),
        }
        self._writer.add_metadata(ROOT_METADATA, root)
        for section, value in (metadata or {}).items():
            text = json.dumps(value, sort_keys=True, allow_nan=True)
            self._writer.add_metadata(SECTION_PREFIX + section, {"json": text})
        for name, media_type, data in attachments or []:
            self.add_attachment(name, media_type, data)
        self._stream.flush()

    def add_attachment(self, name: str, media_type: str, data: bytes, time_s: float = 0.0) -> None:
        """Store a table (bytes) whole in the recording."""
        t = ns_from_s(time_s)
        self._writer.add_attachment(
            create_time=t, log_time=t, name=name, media_type=media_type, data=bytes(data)
        )

    def _channel(self, topic: str, message: str) -> int:
        known = self._channels.get(topic)
        if known is not None:
            channel_id, known_message = known
            if known_message != message:
                raise ValueError(
                    f"topic {topic} carries {known_message}; refusing a {message} on it"
                )
            return channel_id
        if message not in self._schema_ids:
            self._schema_ids[message] = self._writer.register_schema(
                name=full_name(message), encoding="protobuf", data=file_descriptor_set_bytes()
            )
        channel_id = self._writer.register_channel(
            topic=topic, message_encoding="protobuf", schema_id=self._schema_ids[message]
        )
        self._channels[topic] = (channel_id, message)
        self._sequence[channel_id] = 0
        return channel_id

    def write(self, block: Block, topic: str | None = None) -> None:
        """Append one block; its topic follows from its type unless given (log time from the block)."""
        topic = topic or codec.topic_for(block)
        channel_id = self._channel(topic, codec.message_name(block))
        data = codec.encode(block)
        log_time = max(ns_from_s(block.time_s), 0)
        if self._chunk_t0 is not None and (
            log_time - self._chunk_t0 >= self._chunk_ns
            or self._chunk_bytes + len(data) > self._max_chunk_bytes
        ):
            self.flush()
        if self._chunk_t0 is None:
            self._chunk_t0 = log_time
        seq = self._sequence[channel_id]
        self._sequence[channel_id] = seq + 1
        self._writer.add_message(
            channel_id=channel_id, log_time=log_time, data=data, publish_time=log_time, sequence=seq
        )
        self._chunk_bytes += len(data)
        self.bytes_written += len(data)
        self.message_count += 1

    def flush(self) -> None:
        """Close the chunk in progress and hand it to the operating system."""
        self._writer.flush()
        self._chunk_t0 = None
        self._chunk_bytes = 0

    def add_final_metadata(self, section: str, value: object) -> None:
        """A metadata section known only at the end (e.g. ``interrupted``), written when the
        file is finished, after the data and before the summary (the reader finds it
        through the summary's index)."""
        self._final_metadata[section] = value

    def _finish(self) -> None:
        self._closed = True
        try:
            for section, value in self._final_metadata.items():
                self.flush()
                text = json.dumps(value, sort_keys=True, allow_nan=True)
                self._writer.add_metadata(SECTION_PREFIX + section, {"json": text})
            self._writer.finish()
        finally:
            try:
                self._stream.flush()
                os.fsync(self._stream.fileno())
            finally:
                self._stream.close()

    def close(self) -> None:
        """Write the summary, close the file and move it into place; safe to call twice.

        If it cannot be completed (disk full, another writer finished the same output
        first), nothing is left under :attr:`path` by this recorder and the error propagates.
        """
        if self._closed:
            return
        try:
            self._finish()
        except BaseException:
            self._output.abort()
            raise
        self._output.commit()

    def abort(self, keep: bool | None = None) -> Path | None:
        """End a failed recording: the file is removed, or for a live recording
        (``keep_partial_as``) finished as far as it goes and kept under that name, which
        is returned; ``keep=False`` removes it in either case. Safe after :meth:`close` (does nothing)."""
        keep = self._output.keep_partial_as is not None if keep is None else keep
        if not self._closed:
            try:
                if keep:
                    self._finish()
                else:
                    self._closed = True
                    self._stream.close()
            except Exception:  # keep what was flushed, even if the summary cannot be written
                self._stream.close()
        return self._output.abort(keep)

    def __enter__(self):
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: object) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()
