"""Live CAN tooth-time source: any python-can interface -> raw blocks.

``crankpress record --source can --interface socketcan --channel can0`` (or pcan, vector,
kvaser, ... wherever python-can has the hardware; ``virtual`` in the tests). Frames of
the tooth stream (docs/can-frame-layout.md) are decoded by
:class:`~crankpress.acquire.can_stream.ToothStreamDecoder`; the raw frames are recorded
beside the tooth times, and every fault becomes a ``Marker`` on ``/events``.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator

from .can_frames import FrameLayout
from .can_stream import ToothStreamDecoder
from .sources import Source, SourceError

__all__ = ["CanToothSource", "layout_from_args"]


def layout_from_args(args) -> FrameLayout:
    return FrameLayout(tooth_id=args.tooth_id, status_id=args.status_id,
                       extended=args.extended_id, fd=args.fd, channel=args.wheel)


class CanToothSource(Source):
    """Tooth times streamed by a device on a CAN bus, read with python-can.

    The bus is opened when the source is created (so nothing sent after that is
    missed) and shut down by :meth:`close`.

    Parameters
    ----------
    interface, channel : str
        python-can interface name (``socketcan``, ``pcan``, ``vector``, ``virtual`` ...)
        and channel.
    layout : FrameLayout
        Identifiers and variant of the tooth stream.
    bitrate, data_bitrate : int, optional
        Bus bit rates, where the interface sets them.
    timer_hz : float, optional
        Device timer frequency if no status frame will announce it.
    duration_s : float, optional
        Stop after this much tooth time.
    idle_timeout_s : float
        Stop when no frame of the stream arrived for this long (once started).
    start_timeout_s : float
        Give up when the first frame takes longer than this.
    bus_kwargs : dict, optional
        Extra arguments for ``can.Bus``.
    """

    name = "can"

    def __init__(self, interface: str, channel: str, *, layout: FrameLayout | None = None,
                 bitrate: int | None = None, data_bitrate: int | None = None,
                 timer_hz: float | None = None, duration_s: float | None = None,
                 idle_timeout_s: float = 2.0, start_timeout_s: float = 10.0,
                 bus_kwargs: dict | None = None, decoder_kwargs: dict | None = None):
        self.interface, self.channel = str(interface), str(channel)
        self.layout = layout or FrameLayout()
        self.timer_hz = timer_hz
        self.duration_s = duration_s
        self.idle_timeout_s, self.start_timeout_s = idle_timeout_s, start_timeout_s
        self.decoder = ToothStreamDecoder(self.layout, bus_channel=self.channel,
                                          timer_hz=timer_hz, **(decoder_kwargs or {}))
        self._stop = threading.Event()
        self._bitrates = {"bitrate": bitrate, "data_bitrate": data_bitrate}
        kwargs = dict(bus_kwargs or {})
        if bitrate:
            kwargs["bitrate"] = bitrate
        if data_bitrate:
            kwargs["data_bitrate"] = data_bitrate
        if self.layout.fd:
            kwargs.setdefault("fd", True)
        mask = 0x1FFFFFFF if self.layout.extended else 0x7FF
        kwargs["can_filters"] = [
            {"can_id": i, "can_mask": mask, "extended": self.layout.extended}
            for i in (self.layout.tooth_id, self.layout.status_id)]
        self.bus = self._open(kwargs)

    def _open(self, kwargs):
        try:
            import can
        except ImportError as exc:  # pragma: no cover - python-can is a dependency
            raise SourceError("the CAN source needs python-can (pip install python-can)") from exc
        try:
            return can.Bus(interface=self.interface, channel=self.channel, **kwargs)
        except (can.CanError, ImportError, OSError, ValueError, TypeError) as exc:
            raise SourceError(
                f"cannot open CAN interface {self.interface!r} channel {self.channel!r}: {exc} "
                "(is the driver installed and the device connected? `python -m can.logger "
                "--help` lists the interfaces python-can knows)") from exc

    @classmethod
    def from_args(cls, args) -> CanToothSource:
        if not args.interface or args.channel is None:
            raise SourceError("--source can needs --interface NAME and --channel CH")
        return cls(args.interface, args.channel, layout=layout_from_args(args),
                   bitrate=args.bitrate, data_bitrate=args.data_bitrate,
                   timer_hz=args.timer_hz, duration_s=args.duration,
                   idle_timeout_s=args.idle_timeout)

    def metadata(self) -> dict:
        return {
            "can": {"interface": self.interface, "channel": self.channel,
                    "layout": self.layout.to_dict(), **self._bitrates,
                    "document": "docs/can-frame-layout.md"},
            "sensors": {"tooth_wheel": {"channel": self.layout.channel,
                                        "timer_hz": self.timer_hz,
                                        "note": "teeth, missing and timer_hz of each "
                                                "ToothBlock come from the status frames"}},
        }

    def stop(self) -> None:
        """Ask :meth:`blocks` to finish (from another thread); the recording completes."""
        self._stop.set()

    def blocks(self) -> Iterator:
        dec = self.decoder
        started = time.monotonic()
        last = None
        try:
            while not self._stop.is_set():
                msg = self.bus.recv(timeout=0.05)
                now = time.monotonic()
                if msg is None:
                    if last is None and now - started > self.start_timeout_s:
                        raise SourceError(
                            f"no tooth-stream frame (ids 0x{self.layout.tooth_id:X}/"
                            f"0x{self.layout.status_id:X}) within {self.start_timeout_s:g} s "
                            f"on {self.interface}:{self.channel}")
                    if last is not None and now - last > self.idle_timeout_s:
                        break
                    continue
                last = now
                yield from dec.feed_message(msg)
                if self.duration_s is not None and dec._now_s() >= self.duration_s:
                    break
        except KeyboardInterrupt:  # finish the recording cleanly
            pass
        yield from dec.finish()

    def close(self) -> None:
        bus, self.bus = getattr(self, "bus", None), None
        if bus is not None:
            bus.shutdown()
