"""Import CAN log files (.blf, .asc, candump .log, .trc, python-can .csv) into the tooth-stream blocks.

python-can's :class:`can.LogReader` reads the file; every frame goes through the same
:class:`~crankpress.acquire.can_stream.ToothStreamDecoder` as on the live path, so a log of
the frames a live recording saw gives the same blocks. Frames of other identifiers - a
vehicle log carries hundreds - are skipped and only counted.
"""

from __future__ import annotations

import logging
import struct
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, TextIO

import numpy as np

from ..recording.blocks import ToothBlock
from ..recording.info import RecordingKind
from ..wheel import Wheel, WheelError, parse_wheel
from .can_frames import FrameLayout
from .can_source import STREAM_OPTIONS
from .sources import Option, Source, SourceError

if TYPE_CHECKING:
    import can

__all__ = ["CanLogSource", "CAN_LOG_SUFFIXES", "PYTHON_CAN_CSV_HEADER", "is_python_can_csv", "log_end",
           "read_can_log"]

#: Log formats read through python-can (by file suffix).
CAN_LOG_SUFFIXES = (".blf", ".asc", ".log", ".trc")
#: The first line of python-can's CSV log (``can.CSVWriter``; ``can.CSVReader`` reads it back). A
#: ``.csv`` file is a text table (the ``csv`` source) unless it starts with this line.
PYTHON_CAN_CSV_HEADER = "timestamp,arbitration_id,extended,remote,error,dlc,data"


def is_python_can_csv(path: str | Path) -> bool:
    """Whether ``path`` is a ``.csv`` CAN log written by python-can: its first line is
    :data:`PYTHON_CAN_CSV_HEADER` (the one rule; ``import`` then reads it as a CAN log)."""
    path = Path(path)
    if path.suffix.lower() != ".csv":
        return False
    try:
        with open(path, encoding="utf-8-sig", errors="replace") as f:
            first = f.readline(len(PYTHON_CAN_CSV_HEADER) + 3)
    except OSError:
        return False
    return first.strip() == PYTHON_CAN_CSV_HEADER


def _open_log(path):
    """python-can's reader of the log ``path``; a SourceError naming it if there is none."""
    import can

    if not path.exists():
        raise SourceError(f"{path}: no such file")
    if path.suffix.lower() not in CAN_LOG_SUFFIXES and not is_python_can_csv(path):
        raise SourceError(f"{path}: not a CAN log this import reads "
                          f"({', '.join(CAN_LOG_SUFFIXES)}, or a .csv of python-can whose first line is "
                          f"{PYTHON_CAN_CSV_HEADER!r})")
    if path.stat().st_size == 0:
        raise SourceError(f"{path}: the CAN log is empty; give a log with frames")
    try:
        return can.LogReader(str(path))
    except Exception as exc:  # each format's reader fails its own way on a foreign file
        raise SourceError(f"{path}: cannot open as a CAN log: {exc}; check that it is a complete .blf, .asc, "
                          "candump .log or .trc file (export it again from the logger)") from exc


#: The start of a .blf file header: signature, header size, application and API version
#: bytes, then the file size, uncompressed size and object count (python-can's can.io.blf).
_BLF_HEAD = struct.Struct("<4sL8xQ8xL")
#: Bytes at the end of a text log searched for its closing line (``End TriggerBlock`` of .asc).
_TAIL_BYTES = 4096


def log_end(path: str | Path) -> dict | None:
    """Where the log ``path`` ends early, by its own structure, or None when it looks complete.

    A .blf header declares the file's size: a file shorter than that was cut (a copy or a
    writer that stopped), at its own size. A text log (.asc, .log, .trc, .csv) whose last line
    has no line end was cut inside that line, which is not read (a part of a frame line
    would read as another frame); an .asc without its closing ``End TriggerBlock`` line
    (every Vector and python-can writer ends with it) ends early at its size. A text log
    cut exactly at a line end, other than .asc, cannot be told from a shorter one.

    Returns
    -------
    dict or None
        ``ends_at_byte`` (the offset of the first byte not read), ``file_bytes`` and ``detail``.
    """
    path = Path(path)
    size = path.stat().st_size
    with open(path, "rb") as f:
        if path.suffix.lower() == ".blf":
            head = f.read(_BLF_HEAD.size)
            if len(head) < _BLF_HEAD.size or head[:4] != b"LOGG":
                return None  # not a BLF: opening it says so
            declared, objects = _BLF_HEAD.unpack(head)[2:]
            if declared > size:
                return {"ends_at_byte": size, "file_bytes": size,
                        "detail": f"its header declares {declared} bytes and {objects} objects"}
            if objects == 0 and declared < size:
                return {"ends_at_byte": size, "file_bytes": size,
                        "detail": "its header was never completed (the writer did not finish)"}
            return None
        f.seek(max(0, size - _TAIL_BYTES))
        tail = f.read()
    if not tail.endswith((b"\n", b"\r")):
        cut = size - len(tail) + tail.rfind(b"\n") + 1 if b"\n" in tail else 0
        return {"ends_at_byte": cut, "file_bytes": size,
                "detail": f"its last line, {size - cut} bytes, has no line end and is not read"}
    if path.suffix.lower() == ".asc" and b"end triggerblock" not in tail.lower():
        return {"ends_at_byte": size, "file_bytes": size,
                "detail": "no closing 'End TriggerBlock' line, which Vector's and python-can's writers end with"}
    return None


class _LogProblems(logging.Handler):
    """Collects what python-can's readers log at warning level while they read (a line
    they could not parse, a container they skipped), instead of printing it."""

    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self.messages: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.messages.append(record.getMessage())


class _LogLineError(Exception):
    """A line of a text log that the reader could not take as a frame."""


class _LogText:
    """The open text file of a log as python-can's text readers iterate it: counts the lines,
    holds back a last line without its line end (a log cut inside a frame line), and stops
    at a line the reader warned it could not parse (naming the line)."""

    def __init__(self, file: TextIO, problems: _LogProblems) -> None:
        self.file, self.problems, self.line_no, self.line = file, problems, 0, ""

    def __iter__(self) -> _LogText:
        return self

    def __next__(self) -> str:
        if self.problems.messages:
            raise _LogLineError(f"{self.where()}: {self.problems.messages[0]}")
        line = next(self.file)
        if not line.endswith("\n"):
            raise StopIteration  # cut inside the line: log_end says so
        self.line_no, self.line = self.line_no + 1, line
        return line

    def where(self) -> str:
        """``line N ('its text')`` of the line read last."""
        shown = self.line.strip()
        return f"line {self.line_no} ({shown[:60] + ('...' if len(shown) > 60 else '')!r})"

    def close(self) -> None:
        self.file.close()


def read_can_log(path: str | Path) -> Iterator[can.Message]:
    """Yield the ``can.Message`` frames of a log file, in file order (the complete lines of
    a text log, see :func:`log_end`); a line or object that cannot be read is a SourceError
    naming the line (text) or the byte offset (.blf) and the frames read before it."""
    path = Path(path)
    n = 0
    problems = _LogProblems()
    logger = logging.getLogger("can.io")
    logger.addHandler(problems)
    try:
        with _open_log(path) as reader:
            text = hasattr(reader.file, "encoding")
            if text:
                reader.file = _LogText(reader.file, problems)
            it = iter(reader)
            while True:
                try:
                    msg = next(it)
                except StopIteration:
                    break
                except _LogLineError as exc:
                    raise SourceError(f"{path}: {exc}: not a frame line of a {path.suffix} log, after {n} frames; "
                                      "correct or delete the line") from None
                except Exception as exc:  # each format's parser fails its own way (zlib.error, struct.error ...)
                    if text:
                        raise SourceError(f"{path}: {reader.file.where()} is not a frame line of a {path.suffix} log "
                                          f"({type(exc).__name__}: {exc}), after {n} frames; correct or delete "
                                          "the line") from exc
                    raise SourceError(f"{path}: damaged CAN log at byte {_tell(reader.file)}, after {n} frames: "
                                      f"{type(exc).__name__}: {exc}; import the frames before the damage from a copy "
                                      "cut there") from exc
                n += 1
                yield msg
            if text and problems.messages:  # a warning about the last line
                raise SourceError(f"{path}: {reader.file.where()}: {problems.messages[0]}: not a frame line of a "
                                  f"{path.suffix} log, after {n} frames; correct or delete the line")
    finally:
        logger.removeHandler(problems)


def _tell(file: object) -> str:
    try:
        return str(file.tell())  # type: ignore[attr-defined]
    except (OSError, ValueError, AttributeError):
        return "?"


class CanLogSource(Source):
    """A CAN log file as a source (``crankpress import LOG.blf -o OUT.mcap``).

    Parameters
    ----------
    path : str or Path
        The log (.blf, .asc, candump .log, .trc, or a python-can .csv: :func:`is_python_can_csv`).
    layout : FrameLayout
        Identifiers and variant of the tooth stream.
    bus_channel : str
        Bus name of the raw-frame topic ``/raw/can/<bus_channel>``.
    timer_hz : float, optional
        Device timer frequency if the log holds no status frame.
    crank_wheel : str or Wheel, optional
        The crank wheel (a pattern such as ``"36-2-1"``, crankpress.wheel). Either way the
        wheel is detected from the tooth times (a first pass over the log): a stated wheel,
        or the status frame's teeth / missing, that the times contradict is refused naming
        both; a wheel with several gaps (which the status frame cannot describe) is taken
        from the times.
    """

    name = "can-log"
    kind = RecordingKind.CAN_FRAMES
    suffixes = CAN_LOG_SUFFIXES
    description = ("CAN log (.blf, .asc, candump .log, .trc; a .csv written by python-can too) of the tooth "
                   "stream, read with python-can")
    options = (
        Option("--bus-channel", str, "bus name for the raw CAN topic /raw/can/<name> (default can0)", "can0"),
        *STREAM_OPTIONS,
    )
    metadata_sections = ("can",)

    def __init__(self, path: str | Path, *, layout: FrameLayout | None = None, bus_channel: str = "can0",
                 timer_hz: float | None = None, decoder_kwargs: dict | None = None,
                 crank_wheel: str | Wheel | None = None) -> None:
        from .can_stream import ToothStreamDecoder

        self.path = Path(path)
        _open_log(self.path).stop()  # a missing or foreign file fails before any output exists
        self.log_end = log_end(self.path)
        self.frames_read: int | None = None  # frames in the log (the first pass counts them)
        self.layout = layout or FrameLayout()
        try:
            stated = parse_wheel(crank_wheel) if crank_wheel else None
        except WheelError as exc:
            raise SourceError(f"{self.path}: --crank-wheel: {exc}") from None
        wheel = self._wheel(stated, bus_channel, timer_hz, decoder_kwargs or {})
        self.decoder = ToothStreamDecoder(self.layout, bus_channel=bus_channel,
                                          timer_hz=timer_hz, wheel=wheel, **(decoder_kwargs or {}))

    def _wheel(self, stated, bus_channel, timer_hz, kwargs):
        """The wheel of the log's tooth stream: detected from a first pass over its tooth times,
        checked against the stated wheel and the status frame's teeth / missing."""
        from .can_stream import ToothStreamDecoder, tooth_times_s, wheel_contradiction
        from .sampled_edges import detect_wheel

        dec = ToothStreamDecoder(self.layout, bus_channel=bus_channel, timer_hz=timer_hz, **kwargs)
        times = []
        n = 0
        try:
            for msg in read_can_log(self.path):
                n += 1
                times += [tooth_times_s(b) for b in dec.feed_message(msg) if isinstance(b, ToothBlock)]
            times += [tooth_times_s(b) for b in dec.finish() if isinstance(b, ToothBlock)]
            self.frames_read = n
        except SourceError:
            return stated  # the import itself reports what is wrong with the log
        guess = detect_wheel(np.concatenate(times)) if times else None
        found = guess.wheel if guess is not None and guess.share >= 0.5 else None
        if found is None:
            return stated
        status = (dec.teeth, dec.missing) if dec.teeth else None  # the status frame: positions, missing
        bad = wheel_contradiction(found, stated, status)
        if bad is not None:
            raise SourceError(f"{self.path}: {bad[0]} {bad[1]}, the tooth times show {found.name} "
                              f"({guess.describe()}); state --crank-wheel {found.name} or check the log")
        if stated is not None:
            return stated
        return None if found.single_gap else found  # one gap: the status frame's teeth / missing, as always

    @classmethod
    def from_options(cls, path: str | Path, *, bus_channel: str = "can0", tooth_id: int = FrameLayout.tooth_id,
                     status_id: int = FrameLayout.status_id, extended_id: bool = False, fd: bool = False,
                     timer_hz: float | None = None, wheel: str = FrameLayout.channel,
                     crank_wheel: str | None = None) -> CanLogSource:
        """The source of the log ``path`` from its :attr:`options`."""
        layout = FrameLayout(tooth_id=tooth_id, status_id=status_id, extended=extended_id, fd=fd, channel=wheel)
        return cls(path, layout=layout, bus_channel=bus_channel, timer_hz=timer_hz, crank_wheel=crank_wheel)

    def metadata(self) -> dict:
        can = {"log_file": self.path.name, "layout": self.layout.to_dict(), "channel": self.decoder.bus_channel,
               "document": "docs/can-frame-layout.md"}
        if self.log_end is not None:
            can["log_ends_early"] = {**self.log_end, "frames_read": self.frames_read}
        return {"can": can}

    def notes(self) -> list[str]:
        """A warning line when the log ends early (:func:`log_end`): frames after that are lost."""
        if self.log_end is None:
            return []
        e = self.log_end
        return [f"warning: {self.path.name} ends early, at byte {e['ends_at_byte']} of {e['file_bytes']} "
                f"({e['detail']}); {self.frames_read} frames read, what was logged after that is missing"]

    def blocks(self) -> Iterator:
        dec = self.decoder
        for msg in read_can_log(self.path):
            yield from dec.feed_message(msg)
        if dec.counts["frames"] == 0 and dec.counts["ignored_frames"] == 0:
            raise SourceError(f"{self.path}: the CAN log holds no frames")
        if dec.counts["frames"] == 0:
            raise SourceError(
                f"{self.path}: no frame with id 0x{self.layout.tooth_id:X} or "
                f"0x{self.layout.status_id:X} ({dec.counts['ignored_frames']} other frames); "
                "check --tooth-id/--status-id/--extended-id")
        yield from dec.finish()
