"""Import CAN log files (.blf, .asc, candump .log, .trc) into the tooth-stream blocks.

python-can's :class:`can.LogReader` reads the file; every frame goes through the same
:class:`~crankpress.acquire.can_stream.ToothStreamDecoder` as on the live path, so a log of
the frames a live recording saw gives the same blocks. Frames of other identifiers - a
vehicle log carries hundreds - are skipped and only counted.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

from .can_frames import FrameLayout
from .can_stream import ToothStreamDecoder
from .sources import Source, SourceError

__all__ = ["CanLogSource", "CAN_LOG_SUFFIXES", "read_can_log"]

#: Log formats read through python-can (by file suffix).
CAN_LOG_SUFFIXES = (".blf", ".asc", ".log", ".trc")


def read_can_log(path) -> Iterator:
    """Yield the ``can.Message`` frames of a log file, in file order."""
    import can

    path = Path(path)
    if not path.exists():
        raise SourceError(f"{path}: no such file")
    if path.suffix.lower() not in CAN_LOG_SUFFIXES:
        raise SourceError(f"{path}: not a CAN log this import reads "
                          f"({', '.join(CAN_LOG_SUFFIXES)})")
    try:
        reader = can.LogReader(str(path))
    except Exception as exc:
        raise SourceError(f"{path}: cannot open as a CAN log: {exc}") from exc
    with reader:
        try:
            yield from reader
        except (ValueError, IndexError, KeyError, OSError) as exc:
            raise SourceError(f"{path}: damaged CAN log: {exc}") from exc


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
    """

    name = "can-log"

    def __init__(self, path, *, layout: FrameLayout | None = None, bus_channel: str = "can0",
                 timer_hz: float | None = None, decoder_kwargs: dict | None = None):
        self.path = Path(path)
        self.layout = layout or FrameLayout()
        self.decoder = ToothStreamDecoder(self.layout, bus_channel=bus_channel,
                                          timer_hz=timer_hz, **(decoder_kwargs or {}))

    def metadata(self) -> dict:
        return {"can": {"log_file": self.path.name, "layout": self.layout.to_dict(),
                        "channel": self.decoder.bus_channel,
                        "document": "docs/can-frame-layout.md"}}

    def blocks(self) -> Iterator:
        dec = self.decoder
        for msg in read_can_log(self.path):
            yield from dec.feed_message(msg)
        if dec.counts["frames"] == 0:
            raise SourceError(
                f"{self.path}: no frame with id 0x{self.layout.tooth_id:X} or "
                f"0x{self.layout.status_id:X} ({dec.counts['ignored_frames']} other frames); "
                "check --tooth-id/--status-id/--extended-id")
        yield from dec.finish()
