"""Decode a tooth-time CAN stream into raw blocks, flagging every fault.

:class:`ToothStreamDecoder` is fed frames in arrival order - live from a python-can bus
(:mod:`crankpress.acquire.can_source`) or from a log file
(:mod:`crankpress.acquire.can_import`) - and returns typed blocks:

* :class:`~crankpress.recording.blocks.CanFrameBlock`: the frames of the stream's two
  identifiers exactly as received (duplicates and all), on ``/raw/can/<bus>``;
* :class:`~crankpress.recording.blocks.ToothBlock`: the teeth, in sequence order, on
  ``/raw/teeth/<wheel>``; a new block starts after lost teeth;
* :class:`~crankpress.recording.blocks.Marker` on ``/events`` for every fault: lost frames
  (sequence gaps), duplicated, out-of-order and late frames, lost teeth, timer wrap,
  malformed frames, status mismatches. Nothing is silently bridged.

Frames of other identifiers are ignored (counted in ``counts["ignored_frames"]``).
The output depends only on the sequence of frames, never on arrival timing, so the live
path and a log import of the same frames give the same blocks.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numba
import numpy as np

from ..recording.blocks import CanFrameBlock, Marker, ToothBlock
from ..wheel import Wheel
from .can_frames import CLASSIC_TEETH, FrameError, FrameLayout, unpack_classic, unpack_fd, unpack_status
from .sources import SourceError

if TYPE_CHECKING:
    import can

__all__ = ["ToothStreamDecoder", "FAULT_KINDS"]

#: Marker kinds written by the decoder.
FAULT_KINDS = ("lost_frames", "duplicate_frames", "out_of_order_frames", "late_frames",
               "lost_teeth", "timer_wrap", "bad_frame", "status_mismatch")


@numba.njit(cache=True)
def _unwrap_ticks(ticks, bits, prev_raw, prev_unwrapped, unwrapped, wraps):
    """Unwrap latched timer values; mark where the timer wrapped.

    ``unwrapped[i] = unwrapped[i-1] + (ticks[i] - ticks[i-1]) mod 2**bits`` (int64), the
    recursion starting from ``prev_raw``/``prev_unwrapped``; ``wraps[i] = 1`` where the
    raw value decreased (the timer passed 2**bits). Returns the number of wraps.
    """
    mod = np.int64(1) << bits
    last = prev_raw
    acc = prev_unwrapped
    n_wraps = 0
    for i in range(ticks.shape[0]):
        v = np.int64(ticks[i])
        d = (v - last) % mod
        acc += d
        unwrapped[i] = acc
        if v < last:
            wraps[i] = 1
            n_wraps += 1
        else:
            wraps[i] = 0
        last = v
    return n_wraps


class ToothStreamDecoder:
    """Frames of one tooth stream in, raw blocks and fault markers out.

    Parameters
    ----------
    layout : FrameLayout
        Identifiers and variant (classic / FD) of the stream.
    bus_channel : str
        Bus name for the raw-frame topic ``/raw/can/<bus_channel>``.
    timer_hz, teeth, missing : optional
        Stream parameters if known beforehand; otherwise taken from the first status
        frame. A status frame that disagrees is flagged (``status_mismatch``).
    wheel : Wheel, optional
        The crank wheel when it has more than one gap (the status frame carries only its
        positions and missing positions): the ToothBlocks carry its pattern, and ``teeth`` /
        ``missing`` follow from it.
    block_teeth : int
        Teeth per :class:`ToothBlock` (shorter blocks at faults and at the end).
    block_frames : int
        Frames per :class:`CanFrameBlock`.
    reorder_depth : int
        Frames held to put out-of-order arrivals back in sequence; a sequence number
        still missing when more frames than this wait behind it is declared lost.

    Examples
    --------
    Five revolutions of a 60-2 wheel at 1000 rpm, as the simulated ECU sends them (on a
    live bus the loop is ``for msg in bus:``):

    >>> from crankpress.acquire.sim.ecu import SimEcu, ToothWheelConfig, constant_speed_tooth_times
    >>> frames = SimEcu(*constant_speed_tooth_times(1000.0, 5, ToothWheelConfig())).frames()
    >>> dec = ToothStreamDecoder(FrameLayout(), bus_channel="vcan0")
    >>> out = []
    >>> for msg in frames:
    ...     out += dec.feed_message(msg)
    >>> out += dec.finish()
    >>> [type(b).__name__ for b in out], dec.counts["teeth"], dec.counts["lost_teeth"]
    (['ToothBlock', 'ToothBlock', 'CanFrameBlock'], 290, 0)
    """

    def __init__(self, layout: FrameLayout | None = None, *, bus_channel: str = "can0",
                 timer_hz: float | None = None, teeth: int | None = None,
                 missing: int | None = None, block_teeth: int = 232,
                 block_frames: int = 256, reorder_depth: int = 8, wheel: Wheel | None = None) -> None:
        if block_teeth < 1 or block_frames < 1 or not 1 <= reorder_depth <= 64:
            raise ValueError("need block_teeth >= 1, block_frames >= 1, 1 <= reorder_depth <= 64")
        self.FAULT_KINDS = FAULT_KINDS
        self.layout = layout = layout or FrameLayout()
        self.bus_channel = str(bus_channel)
        if wheel is not None:
            teeth, missing = wheel.positions, wheel.missing
        self.pattern = "" if wheel is None or wheel.single_gap else wheel.name
        self.timer_hz, self.teeth, self.missing = timer_hz, teeth, missing
        self._configured = {"timer_hz": timer_hz, "teeth": teeth, "missing": missing}
        self.bits = layout.bits
        self.block_teeth, self.block_frames, self.depth = block_teeth, block_frames, reorder_depth
        self._ids = {layout.tooth_id, layout.status_id}
        self._topic = f"/raw/teeth/{layout.channel}"
        self.counts = {k: 0 for k in FAULT_KINDS}
        self.counts.update(frames=0, teeth=0, ignored_frames=0, status_frames=0)
        # raw frames
        self._t0_host = None
        self._raw_ts: list[float] = []
        self._raw_id: list[int] = []
        self._raw_dlc: list[int] = []
        self._raw_fd: list[bool] = []
        self._raw_ext: list[bool] = []
        self._raw_data = bytearray()
        # sequencing
        self._expected = None
        self._buffer: dict[int, bytes] = {}
        self._emitted: list = [None] * 256
        self._lost_teeth_pending = 0
        # teeth
        self._ticks: list[int] = []
        self._gaps: list[int] = []
        self._first_tooth = 0
        self._next_tooth = 0
        self._fd_counter = None
        self._prev_raw = None
        self._prev_unwrapped = 0
        self._out: list = []
        self._status_seen = False

    # ---- input ----------------------------------------------------------------------
    def feed_message(self, msg: can.Message) -> list:
        """Feed one ``can.Message``; returns the blocks completed by it."""
        if msg.is_error_frame or msg.is_remote_frame:
            if msg.arbitration_id in self._ids:
                self.counts["bad_frame"] += 1
            else:
                self.counts["ignored_frames"] += 1
            return self._take()
        return self.feed(msg.timestamp, msg.arbitration_id, msg.is_extended_id, msg.is_fd,
                         bytes(msg.data))

    def feed(self, timestamp_s: float, arbitration_id: int, is_extended: bool, is_fd: bool,
             data: bytes) -> list:
        """Feed one frame (receive time in s, identifier, flags, payload)."""
        if arbitration_id not in self._ids or bool(is_extended) != self.layout.extended:
            self.counts["ignored_frames"] += 1
            return []
        self._record_raw(timestamp_s, arbitration_id, is_extended, is_fd, data)
        self.counts["frames"] += 1
        if arbitration_id == self.layout.status_id:
            self._on_status(data)
        elif bool(is_fd) != self.layout.fd:
            self._mark("bad_frame", 1, f"tooth frame is_fd={bool(is_fd)}, layout fd={self.layout.fd}")
        elif len(data) < 1:
            self._mark("bad_frame", 1, "empty tooth frame")
        else:
            self._on_tooth_frame(data)
        return self._take()

    def finish(self) -> list:
        """Flush everything held back (end of stream); returns the last blocks."""
        self._release(final=True)
        self._flush_teeth()
        if self._ticks:
            raise SourceError(
                f"{len(self._ticks)} teeth received but no status frame (id "
                f"0x{self.layout.status_id:X}) gave the timer frequency; pass --timer-hz")
        self._flush_raw()
        return self._take()

    # ---- raw frames -----------------------------------------------------------------
    def _record_raw(self, ts, arb, ext, fd, data):
        if self._t0_host is None:
            self._t0_host = float(ts)
        self._raw_ts.append(float(ts) - self._t0_host)
        self._raw_id.append(arb)
        self._raw_dlc.append(len(data))
        self._raw_fd.append(1 if fd else 0)
        self._raw_ext.append(1 if ext else 0)
        self._raw_data += data
        if len(self._raw_id) >= self.block_frames:
            self._flush_raw()

    def _flush_raw(self):
        if not self._raw_id:
            return
        ts = np.array(self._raw_ts, dtype=np.float64)
        self._out.append(CanFrameBlock(
            self.bus_channel, ts, np.array(self._raw_id, dtype=np.uint32),
            np.array(self._raw_dlc, dtype=np.uint8),
            np.frombuffer(bytes(self._raw_data), dtype=np.uint8).copy(),
            np.array(self._raw_fd, dtype=np.uint8), np.array(self._raw_ext, dtype=np.uint8),
            float(ts[0])))
        self._raw_ts, self._raw_id, self._raw_dlc = [], [], []
        self._raw_fd, self._raw_ext, self._raw_data = [], [], bytearray()

    # ---- status ---------------------------------------------------------------------
    def _on_status(self, data):
        self.counts["status_frames"] += 1
        try:
            st = unpack_status(data)
        except FrameError as exc:
            self._mark("bad_frame", 1, str(exc))
            return
        found = {"timer_hz": float(st.timer_hz), "teeth": st.teeth, "missing": st.missing}
        if st.bits != self.bits:
            self._mark("status_mismatch", 1, f"status says {st.bits} timer bits, layout carries {self.bits}")
        for key, value in found.items():
            current = getattr(self, key)
            if current is None:
                setattr(self, key, value)
            elif current != value:
                self._mark("status_mismatch", 1, f"status frame {key}={value}, in use {current}")
        self._status_seen = True

    # ---- sequencing -----------------------------------------------------------------
    def _on_tooth_frame(self, data):
        seq = data[0]
        if self._expected is None:
            self._expected = seq
        d = (seq - self._expected) % 256
        if d >= 128:  # behind the sequence: already put out, or declared lost
            if self._emitted[seq] == data:
                self._mark("duplicate_frames", 1, f"sequence {seq} again")
            else:
                self._mark("late_frames", 1, f"sequence {seq} arrived after it was declared lost")
            return
        if seq in self._buffer:
            self._mark("duplicate_frames", 1, f"sequence {seq} again")
            return
        if self._buffer and d < max((s - self._expected) % 256 for s in self._buffer):
            self._mark("out_of_order_frames", 1, f"sequence {seq} arrived after a later one")
        self._buffer[seq] = data
        self._release(final=False)

    def _release(self, final):
        buf = self._buffer
        while buf:
            exp = self._expected
            data = buf.pop(exp, None)
            if data is not None:
                self._emitted[exp] = data
                self._expected = (exp + 1) % 256
                self._accept(data)
                continue
            if len(buf) <= self.depth and not final:
                break
            d = min((s - exp) % 256 for s in buf)
            self._flush_teeth()
            self._mark("lost_frames", d, f"sequence {exp}..{(exp + d - 1) % 256} missing",
                       first=exp)
            for k in range(d):
                self._emitted[(exp + k) % 256] = None
            self._expected = (exp + d) % 256
            if not self.layout.fd:
                self._lost_teeth_pending += CLASSIC_TEETH * d

    def _accept(self, data):
        try:
            if self.layout.fd:
                _, counter, ticks, gaps = unpack_fd(data)
                ticks = ticks.tolist()
            else:
                _, ticks, gaps = unpack_classic(data)
                counter = None
        except FrameError as exc:
            self._mark("bad_frame", 1, str(exc))
            return
        lost = self._lost_teeth_pending
        self._lost_teeth_pending = 0
        if counter is not None:
            if self._fd_counter is not None:
                lost = (counter - self._fd_counter) % 65536
            self._fd_counter = (counter + len(ticks)) % 65536
        if lost:
            self._flush_teeth()
            self._next_tooth += lost
            self._first_tooth = self._next_tooth
            self._mark("lost_teeth", lost, f"teeth {self._next_tooth - lost}..{self._next_tooth - 1} missing")
        self._ticks += ticks
        self._gaps += gaps
        self._next_tooth += len(ticks)
        if len(self._ticks) >= self.block_teeth:
            self._flush_teeth()

    # ---- teeth ----------------------------------------------------------------------
    def _flush_teeth(self):
        if not self._ticks or self.timer_hz is None:
            return
        n = min(len(self._ticks), self.block_teeth)
        ticks = np.array(self._ticks[:n], dtype=np.uint32)
        gaps = np.array(self._gaps[:n], dtype=np.uint8)
        unwrapped = np.empty(n, dtype=np.int64)
        wraps = np.empty(n, dtype=np.uint8)
        first = self._prev_raw is None
        prev_raw = int(ticks[0]) if first else self._prev_raw
        n_wraps = _unwrap_ticks(ticks, self.bits, prev_raw, self._prev_unwrapped, unwrapped, wraps)
        self._prev_raw = int(ticks[-1])
        self._prev_unwrapped = int(unwrapped[-1])
        t = unwrapped / float(self.timer_hz)
        self._out.append(ToothBlock(self.layout.channel, float(self.timer_hz), self.bits,
                                    self._first_tooth, ticks, gaps, int(self.teeth or 0),
                                    int(self.missing or 0), float(t[0]), self.pattern))
        self.counts["teeth"] += n
        if n_wraps:
            for i in np.flatnonzero(wraps):
                self._mark("timer_wrap", 1, f"{self.bits}-bit timer wrapped at tooth "
                           f"{self._first_tooth + int(i)}", time_s=float(t[i]))
        self._first_tooth += n
        del self._ticks[:n], self._gaps[:n]
        if self._ticks:
            self._flush_teeth()

    # ---- output ---------------------------------------------------------------------
    def _now_s(self) -> float:
        return self._prev_unwrapped / self.timer_hz if self.timer_hz else 0.0

    def _mark(self, kind, count, detail, time_s=None, **extra):
        self.counts[kind] += count
        ext = {"count": str(count), "total": str(self.counts[kind])}
        ext.update({k: str(v) for k, v in extra.items()})
        self._out.append(Marker(self._now_s() if time_s is None else time_s, kind, detail,
                                self._topic, ext))

    def _take(self) -> list:
        out, self._out = self._out, []
        return out
