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

import collections
from dataclasses import replace
from typing import TYPE_CHECKING

import numba
import numpy as np

from ..recording.blocks import CanFrameBlock, Marker, ToothBlock
from ..wheel import Wheel
from .can_frames import CLASSIC_TEETH, FrameError, FrameLayout, unpack_classic, unpack_fd, unpack_status
from .sampled_edges import WheelGuess, detect_wheel
from .sources import SourceError, SourceRefused

if TYPE_CHECKING:
    import can

__all__ = ["ToothStreamDecoder", "FAULT_KINDS", "WheelCheck", "tooth_times_s", "wheel_contradiction",
           "CHECK_REVOLUTIONS"]

#: Revolutions of tooth times a live stream shows before its wheel is taken as known
#: (:class:`WheelCheck`); until then its blocks are held back.
CHECK_REVOLUTIONS = 5
#: A live stream whose wheel is still unclear after this many teeth is recorded as it is.
CHECK_MAX_TEETH = 4096

#: A tooth frame after which the device timer shows at least this many more tooth frames lost than
#: the 8-bit sequence number does (half its range) follows a loss the sequence number cannot show
#: alone (it wraps every 256 frames): 128 frames or more in a row, a bus off, a disconnected adapter.
#: The loss is then counted from the timer, in whole turns of the sequence (see ``_hidden_loss``).
HIDDEN_LOSS_FRAMES = 128
#: Tooth intervals the decoder keeps to know the tooth pitch in timer ticks (their median).
PITCH_INTERVALS = 64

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
        self._expected: int | None = None
        self._buffer: dict[int, bytes] = {}
        self._emitted: list = [None] * 256
        self._lost_teeth_pending = 0
        self._frames_pending = 0  # tooth frames declared lost since the last one accepted
        # teeth
        self._ticks: list[int] = []
        self._gaps: list[int] = []
        self._first_tooth = 0
        self._next_tooth = 0
        self._fd_counter = None
        self._last_tick: int | None = None  # the raw timer value of the last tooth accepted
        self._intervals: collections.deque[int] = collections.deque(maxlen=PITCH_INTERVALS)  # tooth intervals, ticks
        self._frame_teeth = CLASSIC_TEETH if not layout.fd else 0  # teeth per tooth frame (FD: as the last one)
        self._prev_raw = None
        self._prev_unwrapped = 0
        self._last_raw: int | None = None  # the raw timer value and unwrapped ticks of the last tooth
        self._last_unwrapped = 0  # accepted, blocks still being filled included (received_s)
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
        if d >= 128 and self._after_long_loss(data):  # newer by the timer: 128 frames or more lost
            self._release(final=True)  # what was held goes out first, the holes between declared
            d = (seq - self._expected) % 256
            lost = self._hidden_loss(self._frames_since_last(data), d, d)
            if lost:
                self._declare_lost(lost, f"{lost} frames before sequence {seq} missing (the sequence number "
                                         "wrapped; counted from the device timer)")
            d = 0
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
            self._declare_lost(d, f"sequence {exp}..{(exp + d - 1) % 256} missing")

    def _declare_lost(self, n: int, detail: str) -> None:
        """``n`` tooth frames from the expected sequence number on are lost: marked, and their teeth counted."""
        exp = self._expected
        assert exp is not None  # set by the first tooth frame
        self._flush_teeth()
        self._mark("lost_frames", n, detail, first=exp)
        for k in range(min(n, 256)):
            self._emitted[(exp + k) % 256] = None
        self._expected = (exp + n) % 256
        self._frames_pending += n
        if not self.layout.fd:
            self._lost_teeth_pending += CLASSIC_TEETH * n

    # ---- a loss the sequence number cannot show -------------------------------------
    def _first_tick(self, data: bytes) -> int | None:
        """The timer value of a tooth frame's first tooth (None: malformed)."""
        try:
            if self.layout.fd:
                return int(unpack_fd(data)[2][0])
            return int(unpack_classic(data)[1][0])
        except (FrameError, IndexError):
            return None

    def _frames_since_last(self, data: bytes, *, newer: bool = True) -> float | None:
        """Tooth frames the device timer says lie between the last tooth accepted and this frame's first
        (0: none), from the median tooth interval and the wheel's share of present teeth; None while the
        pitch is not known, for a malformed frame, and (``newer``) for a frame whose first tooth is not
        within half the timer's period after the last one (an older frame). The timer's period (2**bits
        ticks) bounds what it can tell: a longer loss is counted modulo it."""
        first = self._first_tick(data)
        if first is None or self._last_tick is None or len(self._intervals) < 8 or not self._frame_teeth:
            return None
        elapsed = (first - self._last_tick) % (1 << self.bits)
        if elapsed == 0 or (newer and elapsed >= 1 << (self.bits - 1)):  # the same tooth, or before it
            return None
        pitch = float(np.median(np.asarray(self._intervals)))
        present = 1.0 - (self.missing or 0) / self.teeth if self.teeth else 1.0
        return max(elapsed / pitch * present - 1.0, 0.0) / self._frame_teeth

    def _after_long_loss(self, data: bytes) -> bool:
        """Whether a frame whose sequence number lies behind is in fact newer than the last tooth (by
        the timer), by at least half of :data:`HIDDEN_LOSS_FRAMES` frames: a late or repeated frame is older."""
        since = self._frames_since_last(data)
        return since is not None and since >= HIDDEN_LOSS_FRAMES / 2

    @staticmethod
    def _hidden_loss(since: float | None, declared: int, shown: int) -> int:
        """The frames lost before a frame: ``shown`` (its sequence number's distance, 0 .. 255) plus the
        whole turns of 256 that bring the count nearest to what the timer says (``since``), when it says
        at least :data:`HIDDEN_LOSS_FRAMES` more than the ``declared`` ones."""
        if since is None or since - declared < HIDDEN_LOSS_FRAMES:
            return shown
        return shown + 256 * max(round((since - shown) / 256), 1 if shown == declared else 0)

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
        since = self._frames_since_last(data, newer=False)  # in sequence: after the last tooth
        declared, self._frames_pending = self._frames_pending, 0
        extra = self._hidden_loss(since, declared, declared) - declared  # whole turns the sequence hid
        if extra:
            self._flush_teeth()
            self._mark("lost_frames", extra, f"{extra} more frames before sequence {data[0]} missing than the "
                       "sequence number shows (it wrapped; counted from the device timer)")
            if not self.layout.fd:
                self._lost_teeth_pending += CLASSIC_TEETH * extra
        lost = self._lost_teeth_pending
        self._lost_teeth_pending = 0
        if counter is not None:
            if self._fd_counter is not None:
                lost = (counter - self._fd_counter) % 65536
            self._fd_counter = (counter + len(ticks)) % 65536
            self._frame_teeth = max(self._frame_teeth, len(ticks))
        mod = 1 << self.bits
        if self._last_tick is not None and not lost and ticks:
            self._intervals.append((int(ticks[0]) - self._last_tick) % mod)
        self._intervals.extend((int(b) - int(a)) % mod for a, b in zip(ticks, ticks[1:]))
        if ticks:
            self._last_tick = int(ticks[-1])
        if lost:
            self._flush_teeth()
            self._next_tooth += lost
            self._first_tooth = self._next_tooth
            self._mark("lost_teeth", lost, f"teeth {self._next_tooth - lost}..{self._next_tooth - 1} missing")
        for tick in ticks:  # as _flush_teeth unwraps them: (t[i] - t[i-1]) mod 2^bits, from the first tooth
            tick = int(tick)
            if self._last_raw is not None:
                self._last_unwrapped += (tick - self._last_raw) % mod
            self._last_raw = tick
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

    def received_s(self) -> float:
        """Device time of the last tooth accepted, s after the first one (0 before the timer
        frequency is known), the teeth of the block still being filled included: what a live
        recording's ``--duration`` is measured by. :meth:`_now_s` (the last tooth of a block
        handed on) lags it by up to ``block_teeth`` teeth, 0.5 s of a 36-1 wheel at 800 rpm."""
        return self._last_unwrapped / self.timer_hz if self.timer_hz else 0.0

    def _mark(self, kind, count, detail, time_s=None, **extra):
        self.counts[kind] += count
        ext = {"count": str(count), "total": str(self.counts[kind])}
        ext.update({k: str(v) for k, v in extra.items()})
        self._out.append(Marker(self._now_s() if time_s is None else time_s, kind, detail,
                                self._topic, ext))

    def _take(self) -> list:
        out, self._out = self._out, []
        return out


def tooth_times_s(block: ToothBlock) -> np.ndarray:
    """Tooth times of a block, s on the decoder's unwrapped time axis."""
    ticks = block.ticks.astype(np.int64)
    d = np.diff(ticks) % (1 << block.bits)
    return block.time_s + np.concatenate([[0], np.cumsum(d)]) / block.timer_hz


def wheel_contradiction(found: Wheel, stated: Wheel | None,
                        status: tuple[int, int] | None) -> tuple[str, str] | None:
    """The first statement of the wheel that the detected wheel ``found`` contradicts, as
    ``(who, name)`` (``("--crank-wheel states", "36-1")``), or None.

    ``stated``: the wheel given by the user; ``status``: the status frame's ``(teeth,
    missing)``, which describes only the pitch positions and the missing ones. A one-gap
    statement agrees when the positions agree and the missing teeth agree, or differ by
    one on a one-gap wheel (a tooth beside the gap lost or split); a wheel with several
    gaps must be the same layout.
    """
    for who, w in (("--crank-wheel states", stated), ("the status frame says", status)):
        if w is None:
            continue
        n, m, name = (w.positions, w.missing, w.name) if isinstance(w, Wheel) else (*w, f"{w[0]}-{w[1]}")
        same = found == w if isinstance(w, Wheel) and not w.single_gap else (
            n == found.positions and (m == found.missing or (found.single_gap and abs(m - found.missing) <= 1)))
        if not same:
            return who, name
    return None


class WheelCheck:
    """Holds a live tooth stream's blocks until its tooth times show the crank wheel.

    The wheel is detected (:func:`crankpress.acquire.sampled_edges.detect_wheel`) once the
    held teeth span :data:`CHECK_REVOLUTIONS` revolutions; a stated wheel, or the status
    frame's teeth / missing, that the times contradict raises a :class:`SourceError`
    naming both (nothing of the stream has been put out yet). With no wheel stated, a
    wheel with several gaps (which the status frame cannot describe) is taken from the
    times: the held :class:`ToothBlock` s and every later one carry its pattern. A stream
    whose wheel is still unclear after :data:`CHECK_MAX_TEETH` teeth, or that ends first,
    is put out as it is, with an ``/events`` Marker ``wheel_not_checked``.

    Parameters
    ----------
    decoder : ToothStreamDecoder
        The stream's decoder (its ``pattern`` / ``teeth`` / ``missing`` are set when a
        wheel is detected).
    stated : Wheel, optional
        The wheel the user stated.
    where : str
        Names the stream in messages (``"virtual:vcan0"``).
    """

    def __init__(self, decoder: ToothStreamDecoder, stated: Wheel | None, where: str,
                 revolutions: int = CHECK_REVOLUTIONS, max_teeth: int = CHECK_MAX_TEETH) -> None:
        self.decoder, self.stated, self.where = decoder, stated, where
        self.revolutions, self.max_teeth = int(revolutions), int(max_teeth)
        self.done = False
        self.guess: WheelGuess | None = None
        self._held: list = []
        self._runs: list[list] = []  # [next sequence number, [tooth times, s]] per contiguous run
        self._n = 0

    def feed(self, blocks: list) -> list:
        """Blocks of the decoder in; the blocks that may be put out now."""
        if self.done:
            return blocks
        self._held += blocks
        if self._add_teeth(blocks):
            guess = self._detect()
            if guess is not None:
                return self._decide(guess)
            if self._n >= self.max_teeth:
                return self._unchecked()
        return []

    def finish(self, blocks: list) -> list:
        """The decoder's last blocks in (end of stream); everything still held out."""
        if self.done:
            return blocks
        self._held += blocks
        self._add_teeth(blocks)
        guess = self._detect()
        return self._decide(guess) if guess is not None else self._unchecked()

    def _add_teeth(self, blocks: list) -> bool:
        """Add the tooth times of ``blocks`` to their contiguous run (lost teeth start a new one)."""
        added = False
        for b in blocks:
            if not isinstance(b, ToothBlock) or len(b) == 0:
                continue
            if not self._runs or self._runs[-1][0] != b.first_tooth:
                self._runs.append([b.first_tooth, []])
            run = self._runs[-1]
            run[0] = b.first_tooth + len(b)
            run[1].append(tooth_times_s(b))
            self._n += len(b)
            added = True
        return added

    def _detect(self) -> WheelGuess | None:
        """The wheel the longest contiguous run of teeth shows clearly, else None."""
        if not self._runs:
            return None
        times = max((np.concatenate(r[1]) for r in self._runs), key=len)
        guess = detect_wheel(times, min_revolutions=self.revolutions)
        if guess is None or guess.wheel is None or guess.share < 0.9:
            return None
        return guess

    def _decide(self, guess: WheelGuess) -> list:
        found = guess.wheel
        assert found is not None
        dec = self.decoder
        # a stated wheel set the decoder's teeth / missing (a status frame that disagrees is
        # marked status_mismatch); otherwise they are the status frame's
        status = (dec.teeth, dec.missing or 0) if dec.teeth and self.stated is None else None
        bad = wheel_contradiction(found, self.stated, status)
        if bad is not None:
            raise SourceRefused(
                f"{self.where}: {bad[0]} {bad[1]}, the tooth times show {found.name} ({guess.describe()}); "
                f"state --crank-wheel {found.name} or check the sensor and the device's wheel setting")
        self.guess, self.done = guess, True
        if self.stated is None and not found.single_gap:
            dec.pattern, dec.teeth, dec.missing = found.name, found.positions, found.missing
            self._held = [replace(b, pattern=found.name, teeth=found.positions, missing=found.missing)
                          if isinstance(b, ToothBlock) else b for b in self._held]
        out, self._held, self._runs = self._held, [], []
        return out

    def _unchecked(self) -> list:
        self.done = True
        out, self._held, self._runs = self._held, [], []
        what = self.stated.name if self.stated is not None else "the status frame's"
        t = min((b.time_s for b in out if isinstance(b, ToothBlock)), default=0.0)
        out.append(Marker(t, "wheel_not_checked",
                          f"{self._n} teeth did not show the crank wheel over {self.revolutions} revolutions; "
                          f"recorded as {what} wheel, unchecked", f"/raw/teeth/{self.decoder.layout.channel}", {}))
        return out
