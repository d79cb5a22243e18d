"""Import CAN log files (.blf, .asc, candump .log, .trc) into the tooth-stream blocks.

python-can's :class:`can.LogReader` reads the file; every frame goes through the same
:class:`~crankpress.acquire.can_stream.ToothStreamDecoder` as on the live path, so a log of
the frames a live recording saw gives the same blocks. Frames of other identifiers - a
vehicle log carries hundreds - are skipped and only counted.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ..recording.blocks import ToothBlock
from ..recording.info import RecordingKind
from ..wheel import Wheel, WheelError, parse_wheel
from .can_frames import FrameLayout
from .can_source import STREAM_OPTIONS
from .can_stream import ToothStreamDecoder
from .sampled_edges import detect_wheel
from .sources import Option, Source, SourceError

if TYPE_CHECKING:
    import can

__all__ = ["CanLogSource", "CAN_LOG_SUFFIXES", "read_can_log"]

#: Log formats read through python-can (by file suffix).
CAN_LOG_SUFFIXES = (".blf", ".asc", ".log", ".trc")


def _open_log(path):
    """python-can's reader of the log ``path``; a SourceError naming it if there is none."""
    import can

    if not path.exists():
        raise SourceError(f"{path}: no such file")
    if path.suffix.lower() not in CAN_LOG_SUFFIXES:
        raise SourceError(f"{path}: not a CAN log this import reads "
                          f"({', '.join(CAN_LOG_SUFFIXES)})")
    if path.stat().st_size == 0:
        raise SourceError(f"{path}: the CAN log is empty")
    try:
        return can.LogReader(str(path))
    except Exception as exc:  # each format's reader fails its own way on a foreign file
        raise SourceError(f"{path}: cannot open as a CAN log: {exc}") from exc


def read_can_log(path: str | Path) -> Iterator[can.Message]:
    """Yield the ``can.Message`` frames of a log file, in file order."""
    path = Path(path)
    n = 0
    with _open_log(path) as reader:
        it = iter(reader)
        while True:
            try:
                msg = next(it)
            except StopIteration:
                return
            except Exception as exc:  # each format's parser fails its own way (zlib.error, struct.error ...)
                raise SourceError(f"{path}: damaged CAN log after {n} frames: {type(exc).__name__}: {exc}; "
                                  "the frames before the damage can be imported from a truncated copy") from exc
            n += 1
            yield msg


def _tooth_times(block: ToothBlock) -> np.ndarray:
    """Tooth times of a block, s on the decoder's unwrapped time axis."""
    ticks = block.ticks.astype(np.int64)
    d = np.diff(ticks) % (1 << block.bits)
    return block.time_s + np.concatenate([[0], np.cumsum(d)]) / block.timer_hz


class CanLogSource(Source):
    """A CAN log file as a source (``crankpress import LOG.blf -o OUT.mcap``).

    Parameters
    ----------
    path : str or Path
        The log (.blf, .asc, candump .log, .trc).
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
    description = "CAN log (.blf, .asc, candump .log, .trc) of the tooth stream, read with python-can"
    options = (
        Option("--bus-channel", str, "bus name for the raw CAN topic /raw/can/<name> (default can0)", "can0"),
        *STREAM_OPTIONS,
        Option("--crank-wheel", str, "crank wheel pattern, e.g. 60-2, 36-2-1, 36-2-2-2 (default: detected from "
                                     "the tooth times)"),
    )
    metadata_sections = ("can",)

    def __init__(self, path: str | Path, *, layout: FrameLayout | None = None, bus_channel: str = "can0",
                 timer_hz: float | None = None, decoder_kwargs: dict | None = None,
                 crank_wheel: str | Wheel | None = None) -> None:
        self.path = Path(path)
        _open_log(self.path).stop()  # a missing or foreign file fails before any output exists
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
        dec = ToothStreamDecoder(self.layout, bus_channel=bus_channel, timer_hz=timer_hz, **kwargs)
        times = []
        try:
            for msg in read_can_log(self.path):
                times += [_tooth_times(b) for b in dec.feed_message(msg) if isinstance(b, ToothBlock)]
            times += [_tooth_times(b) for b in dec.finish() if isinstance(b, ToothBlock)]
        except SourceError:
            return stated  # the import itself reports what is wrong with the log
        guess = detect_wheel(np.concatenate(times)) if times else None
        found = guess.wheel if guess is not None and guess.share >= 0.5 else None
        if found is None:
            return stated
        status = (dec.teeth, dec.missing) if dec.teeth else None  # the status frame: positions, missing
        for what, w in (("--crank-wheel states", stated), ("the status frame says", status)):
            if w is None:
                continue
            n, m, name = (w.positions, w.missing, w.name) if isinstance(w, Wheel) else (*w, f"{w[0]}-{w[1]}")
            same = found == w if isinstance(w, Wheel) and not w.single_gap else (
                n == found.positions and (m == found.missing or (found.single_gap and abs(m - found.missing) <= 1)))
            if not same:
                raise SourceError(f"{self.path}: {what} {name}, the tooth times show {found.name} "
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
        return {"can": {"log_file": self.path.name, "layout": self.layout.to_dict(),
                        "channel": self.decoder.bus_channel,
                        "document": "docs/can-frame-layout.md"}}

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
