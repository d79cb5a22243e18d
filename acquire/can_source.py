"""Live CAN tooth-time source: any python-can interface -> raw blocks.

``crankpress record --source can --interface socketcan --channel can0`` (or pcan, vector,
kvaser, ... wherever python-can has the hardware; ``virtual`` in the tests). Frames of
the tooth stream (docs/can-frame-layout.md) are decoded by
:class:`~crankpress.acquire.can_stream.ToothStreamDecoder`; the raw frames are recorded
beside the tooth times, and every fault becomes a ``Marker`` on ``/events``. The crank
wheel (``--crank-wheel``, or detected) is checked against the tooth times of the first
revolutions (:class:`~crankpress.acquire.can_stream.WheelCheck`) before anything is recorded.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from typing import Any

from ..number_format import number
from ..recording.info import RecordingKind
from ..wheel import Wheel, WheelError, parse_wheel
from .can_frames import FrameLayout
from .sources import DURATION_S, Option, Source, SourceError, SourceRefused

#: How long a stream not seen within the start time-out listens to the whole bus for its identifiers, s.
SURVEY_S = 1.0

__all__ = ["CanToothSource", "STREAM_OPTIONS", "layout_from_args"]


def parse_can_id(text: str) -> int:
    """A CAN identifier written in decimal or as ``0x`` hex (``"0x3A0"`` -> 928)."""
    return int(text, 0)


#: Options of the tooth-stream layout, shared by the live source and the CAN log import.
STREAM_OPTIONS = (
    Option("--tooth-id", parse_can_id, f"identifier of the tooth frames (default 0x{FrameLayout.tooth_id:X})",
           FrameLayout.tooth_id),
    Option("--status-id", parse_can_id, f"identifier of the status frame (default 0x{FrameLayout.status_id:X})",
           FrameLayout.status_id),
    Option("--extended-id", bool, "the stream uses 29-bit identifiers", False),
    Option("--fd", bool, "CAN FD variant of the layout (64-byte tooth frames)", False),
    Option("--timer-hz", number(float, above=0, unit="Hz"),
           "device timer frequency, Hz (default: from the status frame)"),
    Option("--wheel", str, f"wheel name in the recording (default {FrameLayout.channel})", FrameLayout.channel),
    Option("--crank-wheel", str, "crank wheel pattern, e.g. 60-2, 36-2-1, 36-2-2-2 (default: detected from "
                                 "the tooth times; --source sim-teeth: the wheel simulated, default 60-2)"),
)


def layout_from_args(args: Any) -> FrameLayout:
    """The :class:`FrameLayout` of parsed :data:`STREAM_OPTIONS` (any object with those attributes)."""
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
    crank_wheel : str or Wheel, optional
        The crank wheel (a pattern such as ``"36-2-1"``, crankpress.wheel). Either way the
        first :data:`~crankpress.acquire.can_stream.CHECK_REVOLUTIONS` revolutions of tooth
        times are held back and the wheel detected from them: a stated wheel, or the status
        frame's teeth / missing, that they contradict stops the recording (a
        :class:`SourceError` naming both); with no wheel stated, a wheel with several gaps
        is taken from the times.
    bus_kwargs : dict, optional
        Extra arguments for ``can.Bus``.
    """

    name = "can"
    kind = RecordingKind.CAN_FRAMES
    description = "tooth times streamed on a CAN bus, read live with python-can (docs/can-frame-layout.md)"
    options = (
        Option("--interface", str, "python-can interface: socketcan, pcan, vector, kvaser, virtual ..."),
        Option("--channel", str, "python-can channel, e.g. can0, PCAN_USBBUS1, 0"),
        Option("--bitrate", number(int, at_least=1, unit="bit/s"), "CAN bit rate, bit/s (where the interface sets it)"),
        Option("--data-bitrate", number(int, at_least=1, unit="bit/s"), "CAN FD data-phase bit rate, bit/s"),
        Option("--duration", DURATION_S, "stop after this much recorded time, s (default: until idle)"),
        Option("--idle-timeout", number(float, above=0, unit="s"),
               "stop when no frame arrived for this long, s (default 2)", 2.0),
        *STREAM_OPTIONS,
    )
    metadata_sections = ("can", "sensors")

    def __init__(self, interface: str, channel: str, *, layout: FrameLayout | None = None,
                 bitrate: int | None = None, data_bitrate: int | None = None,
                 timer_hz: float | None = None, duration_s: float | None = None,
                 idle_timeout_s: float = 2.0, start_timeout_s: float = 10.0,
                 bus_kwargs: dict | None = None, decoder_kwargs: dict | None = None,
                 crank_wheel: str | Wheel | None = None) -> None:
        from .can_stream import ToothStreamDecoder

        self.interface, self.channel = str(interface), str(channel)
        self.layout = layout or FrameLayout()
        self.timer_hz = timer_hz
        self.duration_s = duration_s
        #: what ended the last :meth:`blocks` (the idle time-out, the duration, a stop request), for the summary
        self.ended_by = ""
        self.idle_timeout_s, self.start_timeout_s = idle_timeout_s, start_timeout_s
        try:
            self.crank_wheel = parse_wheel(crank_wheel) if crank_wheel else None
        except WheelError as exc:
            raise SourceError(f"--crank-wheel: {exc}") from None
        self.decoder = ToothStreamDecoder(self.layout, bus_channel=self.channel,
                                          timer_hz=timer_hz, wheel=self.crank_wheel, **(decoder_kwargs or {}))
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
    def from_options(cls, *, interface: str | None = None, channel: str | None = None, bitrate: int | None = None,
                     data_bitrate: int | None = None, duration: float | None = None, idle_timeout: float = 2.0,
                     tooth_id: int = FrameLayout.tooth_id, status_id: int = FrameLayout.status_id,
                     extended_id: bool = False, fd: bool = False, timer_hz: float | None = None,
                     wheel: str = FrameLayout.channel, crank_wheel: str | None = None) -> CanToothSource:
        """The source from its :attr:`options` (``--interface`` and ``--channel`` are required)."""
        if not interface or channel is None:
            raise SourceError("--source can needs --interface NAME and --channel CH")
        layout = FrameLayout(tooth_id=tooth_id, status_id=status_id, extended=extended_id, fd=fd, channel=wheel)
        return cls(interface, channel, layout=layout, bitrate=bitrate, data_bitrate=data_bitrate,
                   timer_hz=timer_hz, duration_s=duration, idle_timeout_s=idle_timeout, crank_wheel=crank_wheel)

    @classmethod
    def recording_stem(cls, *, channel: str | None = None, **options: Any) -> str:
        return f"{cls.name}_{channel or 'run'}"

    def metadata(self) -> dict:
        from .can_stream import CHECK_REVOLUTIONS

        return {
            "can": {"interface": self.interface, "channel": self.channel,
                    "layout": self.layout.to_dict(), **self._bitrates,
                    "document": "docs/can-frame-layout.md"},
            "sensors": {"tooth_wheel": {"channel": self.layout.channel,
                                        "timer_hz": self.timer_hz,
                                        "crank_wheel": self.crank_wheel.name if self.crank_wheel else "detected",
                                        "note": "teeth, missing and timer_hz of each ToothBlock come from the "
                                                "status frames, the pattern from --crank-wheel or the tooth "
                                                f"times of the first {CHECK_REVOLUTIONS} revolutions"}},
        }

    def stop(self) -> None:
        """Ask :meth:`blocks` to finish (from another thread); the recording completes."""
        self._stop.set()

    def blocks(self) -> Iterator:
        from .can_stream import WheelCheck

        dec = self.decoder
        check = WheelCheck(dec, self.crank_wheel, f"{self.interface}:{self.channel}")
        started = time.monotonic()
        last = None
        self.ended_by = "a stop request"
        try:
            while not self._stop.is_set():
                msg = self.bus.recv(timeout=0.05)
                now = time.monotonic()
                if msg is None:
                    if last is None and now - started > self.start_timeout_s:
                        self._refuse_silence()
                    if last is not None and now - last > self.idle_timeout_s:
                        self.ended_by = (f"no frame for {self.idle_timeout_s:g} s (--idle-timeout), "
                                         f"{dec.received_s():.3g} s of tooth time after the first tooth")
                        break
                    continue
                last = now
                yield from check.feed(dec.feed_message(msg))
                if self.duration_s is not None and dec.received_s() >= self.duration_s:
                    self.ended_by = f"--duration {self.duration_s:g} s reached"
                    break
        except KeyboardInterrupt:  # finish the recording cleanly
            self.ended_by = "Ctrl-C"
        yield from check.finish(dec.finish())

    def _refuse_silence(self) -> None:
        """Raise the error of a stream not seen within the start time-out. The bus's filters pass the
        stream's two identifiers only, so it then listens to the whole bus for up to
        :data:`SURVEY_S` s: a silent bus is a :class:`SourceError`, one carrying other identifiers a
        :class:`SourceRefused` that names them (a wrong ``--tooth-id``, ``--status-id`` or
        ``--extended-id``)."""
        import collections

        lay = self.layout
        what = (f"no tooth-stream frame ({'29' if lay.extended else '11'}-bit ids 0x{lay.tooth_id:X}/"
                f"0x{lay.status_id:X}) within {self.start_timeout_s:g} s on {self.interface}:{self.channel}")
        seen: collections.Counter[tuple[int, bool]] = collections.Counter()
        try:
            self.bus.set_filters(None)
            until = time.monotonic() + SURVEY_S
            while time.monotonic() < until and sum(seen.values()) < 1000:
                msg = self.bus.recv(timeout=0.05)
                if msg is not None and not msg.is_error_frame:
                    seen[(msg.arbitration_id, bool(msg.is_extended_id))] += 1
        except Exception:  # noqa: BLE001 - an interface that cannot drop its filters: the plain error
            seen.clear()
        if not seen:
            raise SourceError(what)
        ids = ", ".join(f"0x{i:X}{' (29-bit)' if ext else ''}" for (i, ext), _ in seen.most_common(6))
        raise SourceRefused(
            f"{what}; the bus carries other identifiers ({ids}{', ...' if len(seen) > 6 else ''} in "
            f"{sum(seen.values())} frames over {SURVEY_S:g} s): give the stream's with --tooth-id and --status-id "
            "(29-bit ones with --extended-id)")

    def close(self) -> None:
        bus, self.bus = getattr(self, "bus", None), None
        if bus is not None:
            bus.shutdown()
