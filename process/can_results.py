"""Per-cycle results on a CAN bus, and the DBC that describes them (docs/can-results.md).

One definition, :func:`results_layout`, says where every figure of
:class:`~crankpress.recording.blocks.CycleMetrics` (:func:`can_figures`) sits on the bus: its message,
start bit, scale, offset and unit. :func:`results_dbc` writes it as a DBC with cantools (the
shipped ``crankpress_results.dbc`` is its output for the defaults), :class:`ResultsEncoder`
packs a block's figures into frames by the same layout without cantools, and
:class:`ResultsCanSink` sends them on a python-can bus as the live pipeline hands on each
block (``record --process --results-can``); :func:`write_results_log` writes a processed
file's results to a CAN log (.asc, .blf) instead.

The layout: per indicated cylinder ``c`` (1 .. :data:`MAX_CYLINDERS`) messages
``base + 32 c + g`` (``g`` = 0, 1, ... the figure groups), each with the cycle counter
(cycle mod 256, 8 bit), the cycle's :class:`~crankpress.recording.blocks.CycleFlag` bits
(8 bit) and up to 3 figures (classic CAN, 8 bytes) or 31 (CAN FD, 64 bytes) of 16 bit each,
Intel byte order, unsigned raw values ``raw = round((value - offset) / scale)``. A NaN figure
(not known for that cycle) is sent as :data:`INVALID_RAW` (0xFFFF, the value table's
``invalid``); a figure beyond its range is sent as the range's end and flagged: its message's flags
byte carries :data:`BEYOND_RANGE_FLAG` (never a value that wraps round, nor one that passes for
measured). The status message ``base`` (a rolling counter, the sender's state, the last complete
cycle, the cylinders and the figures per cylinder) follows every complete cycle and marks the start
and the end.
"""

from __future__ import annotations

import math
import struct
from collections import OrderedDict
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, fields
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from ..recording.blocks import CycleMetrics, Marker

__all__ = ["ResultsCanError", "FigureEncoding", "ResultsLayout", "results_layout", "results_dbc",
           "shipped_dbc_path", "ResultsEncoder", "ResultsCanSink", "open_results_bus", "parse_bus",
           "write_results_log", "LOG_WRITERS", "DEFAULT_BASE_ID", "MAX_CYLINDERS", "INVALID_RAW", "DBC_EXTRA_HINT",
           "BEYOND_RANGE_FLAG"]

#: Identifier of the status message; the figure messages follow it (:func:`results_layout`).
DEFAULT_BASE_ID = 0x400
#: Cylinders the layout has messages for (a V12 at most).
MAX_CYLINDERS = 12
#: Identifiers per cylinder: room for 32 figure messages (96 figures on classic CAN).
ID_STRIDE = 32
#: Raw value of a figure not known for that cycle (NaN); the value table names it ``invalid``.
INVALID_RAW = 0xFFFF
#: Largest raw value of a known figure (the top of its range).
MAX_RAW = INVALID_RAW - 1
#: Bit of a figure message's flags byte: a figure of this message lay beyond its range and is sent
#: as the range's end (the top bit of the byte, which no :class:`~crankpress.recording.blocks.CycleFlag` uses).
BEYOND_RANGE_FLAG = 0x80
#: Bits of a figure's raw value.
FIGURE_BITS = 16
#: Bytes before the figures in every figure message: the cycle counter and the flags.
HEADER_BYTES = 2
#: Sender states of the status message.
STATES = {0: "started", 1: "running", 2: "finished"}
#: The ``pip`` line that brings cantools, for the DBC writer's error.
DBC_EXTRA_HINT = "pip install 'crankpress[dbc]'"
#: Name of the shipped DBC (the defaults: classic CAN, :data:`DEFAULT_BASE_ID`, 11-bit identifiers).
SHIPPED_DBC = "crankpress_results.dbc"


class ResultsCanError(ValueError):
    """A results bus that cannot be opened, a layout that does not fit, cantools missing."""


@dataclass(frozen=True)
class FigureEncoding:
    """How one figure is sent: ``value = raw * scale_per_bit + offset`` (``raw`` 0 .. 0xFFFE).

    ``scale_per_bit`` is the resolution, in ``unit``; the range is ``offset .. offset +
    0xFFFE * scale_per_bit``.
    """

    unit: str
    scale_per_bit: float
    offset: float

    @property
    def minimum(self) -> float:
        return self.offset

    @property
    def maximum(self) -> float:
        return round(self.offset + MAX_RAW * self.scale_per_bit, 9)


#: Encoding by the unit a figure's name ends with (the longest suffix that fits wins). A
#: figure whose range this does not cover gets its own line in :data:`FIGURE_ENCODINGS`.
UNIT_ENCODINGS: dict[str, FigureEncoding] = {
    "_bar": FigureEncoding("bar", 0.01, -50.0),  # -50 .. 605.34 bar: Pmax of a diesel, a negative PMEP
    "_deg": FigureEncoding("deg", 0.01, -327.67),  # -327.67 .. 327.67 deg after firing TDC
    "_bar_deg": FigureEncoding("bar/deg", 0.001, -32.767),  # a pressure rise rate, -32.767 .. 32.767
    "_bar_per_deg": FigureEncoding("bar/deg", 0.001, -32.767),
    "_j": FigureEncoding("J", 0.25, -1000.0),  # heat per cycle: -1000 .. 15383.5 J
    "_kj": FigureEncoding("kJ", 0.001, -10.0),
    "_hz": FigureEncoding("Hz", 0.5, 0.0),  # 0 .. 32767 Hz (a knock frequency)
    "_khz": FigureEncoding("kHz", 0.001, 0.0),
    "_pct": FigureEncoding("%", 0.01, -50.0),  # -50 .. 605.34 %
    "_fraction": FigureEncoding("1", 0.0001, -1.0),  # -1 .. 5.5534
    "_k": FigureEncoding("K", 0.1, 0.0),  # 0 .. 6553.4 K
    "_s": FigureEncoding("s", 0.0001, 0.0),  # 0 .. 6.5534 s
    "_ms": FigureEncoding("ms", 0.01, 0.0),  # 0 .. 655.34 ms
}
#: Encoding of a figure by its name, where its unit's in :data:`UNIT_ENCODINGS` does not fit.
FIGURE_ENCODINGS: dict[str, FigureEncoding] = {
    "pmax_bar": FigureEncoding("bar", 0.01, 0.0),  # 0 .. 655.34 bar
    "pmax_sample_bar": FigureEncoding("bar", 0.01, 0.0),
    "n_compression": FigureEncoding("1", 0.0001, 0.0),  # a polytropic index: 0 .. 6.5534
    "n_expansion": FigureEncoding("1", 0.0001, 0.0),
    "knock_mapo_bar": FigureEncoding("bar", 0.001, 0.0),  # 0 .. 65.534 bar: a knock amplitude
    "knock_noise_bar": FigureEncoding("bar", 0.001, 0.0),
    "knock_integral_bar_deg": FigureEncoding("bar deg", 0.01, 0.0),  # an integral over crank angle, 0 .. 655.34
}
#: Encoding of an integer field (a count, a class): the raw value itself.
INTEGER_ENCODING = FigureEncoding("", 1.0, 0.0)


#: Fields of :class:`~crankpress.recording.blocks.CycleMetrics` that are no figure on the bus:
#: which cycle and cylinder (the message and its counter), the firing TDC and the time, the
#: source's name, the flags (every message's header); and a prediction's error bars (``*_band_*``,
#: NaN when measured).
NOT_SENT = ("cycle", "cylinder", "firing_tdc_deg", "time_s", "source", "flags")


def can_figures() -> tuple[str, ...]:
    """The figures sent, in their order on the bus: every number of
    :class:`~crankpress.recording.blocks.CycleMetrics` but :data:`NOT_SENT` and the ``*_band_*``
    fields, in the block's field order (a field added at its end takes the next place)."""
    from ..recording.blocks import CycleMetrics

    return tuple(f.name for f in fields(CycleMetrics)
                 if f.name not in NOT_SENT and "_band_" not in f.name and f.type in ("float", "int", float, int))


def figure_encoding(name: str) -> FigureEncoding:
    """The :class:`FigureEncoding` of figure ``name`` (:data:`FIGURE_ENCODINGS`, else by its unit)."""
    from ..recording.blocks import CycleMetrics

    if name in FIGURE_ENCODINGS:
        return FIGURE_ENCODINGS[name]
    kind = {f.name: f.type for f in fields(CycleMetrics)}.get(name)
    if kind in ("int", int):
        return INTEGER_ENCODING
    units = sorted((s for s in UNIT_ENCODINGS if name.endswith(s)), key=len, reverse=True)
    if not units:
        raise ResultsCanError(
            f"figure {name!r} has no CAN encoding (its name ends in none of the units "
            f"{', '.join(sorted(UNIT_ENCODINGS))}): add it to FIGURE_ENCODINGS in process/can_results.py "
            "(unit, resolution, offset) and regenerate the DBC (docs/can-results.md)")
    return UNIT_ENCODINGS[units[0]]


@dataclass(frozen=True)
class SignalSpec:
    """One figure in one message: its name on the bus, start bit and encoding."""

    figure: str
    signal: str
    start_bit: int
    encoding: FigureEncoding


@dataclass(frozen=True)
class MessageSpec:
    """One figure message of one cylinder."""

    frame_id: int
    name: str
    cylinder: int
    group: int
    signals: tuple[SignalSpec, ...]


@dataclass(frozen=True)
class ResultsLayout:
    """Where every figure of every cylinder goes (:func:`results_layout`)."""

    base_id: int
    fd: bool
    extended: bool
    figures: tuple[str, ...]
    messages: tuple[MessageSpec, ...]

    @property
    def frame_bytes(self) -> int:
        return 64 if self.fd else 8

    @property
    def figures_per_frame(self) -> int:
        return (self.frame_bytes - HEADER_BYTES) * 8 // FIGURE_BITS

    @property
    def status_id(self) -> int:
        return self.base_id

    def cylinder_messages(self, cylinder: int) -> tuple[MessageSpec, ...]:
        return tuple(m for m in self.messages if m.cylinder == cylinder)


def results_layout(*, base_id: int = DEFAULT_BASE_ID, fd: bool = False, extended: bool = False,
                   figures: Sequence[str] | None = None) -> ResultsLayout:
    """The one definition of the results on the bus (docs/can-results.md, "Messages").

    Parameters
    ----------
    base_id : int
        Identifier of the status message; cylinder ``c``'s figure message ``g`` is
        ``base_id + 32 c + g``.
    fd : bool
        CAN FD frames of 64 bytes (31 figures each) instead of classic 8-byte frames (3 each).
    extended : bool
        29-bit identifiers.
    figures : sequence of str, optional
        The figures to send (default :func:`can_figures`).
    """
    names = tuple(figures) if figures is not None else can_figures()
    per = ((64 if fd else 8) - HEADER_BYTES) * 8 // FIGURE_BITS
    groups = [names[i:i + per] for i in range(0, len(names), per)]
    if len(groups) > ID_STRIDE:
        raise ResultsCanError(f"{len(names)} figures need {len(groups)} messages per cylinder, more than the "
                              f"{ID_STRIDE} of the identifier layout; send them on CAN FD (--results-fd)")
    top = 0x1FFFFFFF if extended else 0x7FF
    last = base_id + ID_STRIDE * MAX_CYLINDERS + ID_STRIDE - 1
    if not 0 <= base_id or last > top:
        raise ResultsCanError(
            f"--results-base-id 0x{base_id:X}: the results take identifiers 0x{base_id:X} .. 0x{last:X}, "
            f"beyond the {'29' if extended else '11'}-bit range (up to 0x{top:X}); choose a base of at most "
            f"0x{top - last + base_id:X}" + ("" if extended else ", or --results-extended-id"))
    messages = []
    for cyl in range(1, MAX_CYLINDERS + 1):
        for g, group in enumerate(groups):
            sigs = tuple(SignalSpec(name, f"C{cyl}_{name}", HEADER_BYTES * 8 + FIGURE_BITS * k, figure_encoding(name))
                         for k, name in enumerate(group))
            messages.append(MessageSpec(base_id + ID_STRIDE * cyl + g, f"CP_Cyl{cyl}_Figures{g}", cyl, g, sigs))
    return ResultsLayout(base_id, fd, extended, names, tuple(messages))


def _cantools() -> Any:
    try:
        import cantools
    except ImportError:
        raise ResultsCanError(f"writing a DBC needs cantools; install it with {DBC_EXTRA_HINT}") from None
    return cantools


def _flag_names() -> str:
    from ..recording.blocks import CycleFlag

    return ", ".join(f"{int(f)} {f.name}" for f in CycleFlag)


def results_database(layout: ResultsLayout) -> Any:
    """The layout as a ``cantools.database.can.Database``."""
    _cantools()
    from cantools.database.can import Database, Message, Node, Signal
    from cantools.database.conversion import BaseConversion

    sender = "crankpress"
    per_frame = layout.figures_per_frame

    def header(prefix: str) -> list:
        return [Signal(f"{prefix}_cycle_counter", 0, 8, minimum=0, maximum=255,
                       comment="engine cycle number mod 256: the frames of one cylinder and cycle carry the same"),
                Signal(f"{prefix}_flags", 8, 8, minimum=0, maximum=255,
                       comment=f"CycleFlag bits, why the figures cannot be right (0 = none known): {_flag_names()}; "
                               f"{BEYOND_RANGE_FLAG}: a figure of this message lay beyond its range and is sent as "
                               "the range's end")]

    messages = [Message(layout.status_id, "CP_Status", 8, [
        Signal("status_counter", 0, 8, minimum=0, maximum=255, comment="rolling counter of the status frames"),
        Signal("status_state", 8, 8, minimum=0, maximum=255,
               conversion=BaseConversion.factory(choices=OrderedDict(STATES.items())),
               comment="the sender: started (before the first cycle), running, finished (the recording ended)"),
        Signal("status_last_cycle", 16, 32, minimum=0, maximum=0xFFFFFFFE,
               conversion=BaseConversion.factory(choices=OrderedDict([(0xFFFFFFFF, "none")])),
               comment="number of the last engine cycle whose frames are all sent (none: no cycle yet)"),
        Signal("status_cylinders", 48, 8, minimum=0, maximum=MAX_CYLINDERS,
               comment="the engine's cylinders (those indicated send their figure messages every cycle)"),
        Signal("status_figures", 56, 8, minimum=0, maximum=255,
               comment="figures per cylinder: a DBC with another count describes another release"),
    ], comment="crankpress results: status, after every complete engine cycle and at the start and the end",
        senders=[sender], is_extended_frame=layout.extended)]
    for m in layout.messages:
        sigs = header(f"C{m.cylinder}")
        for s in m.signals:
            e = s.encoding
            conv = BaseConversion.factory(scale=e.scale_per_bit, offset=e.offset,
                                          choices=OrderedDict([(INVALID_RAW, "invalid")]))
            sigs.append(Signal(s.signal, s.start_bit, FIGURE_BITS, conversion=conv, minimum=e.minimum,
                               maximum=e.maximum, unit=e.unit or None,
                               comment=f"{s.figure} of cylinder {m.cylinder}, resolution {e.scale_per_bit:g} "
                                       f"{e.unit}; 0xFFFF: invalid (not known for this cycle)".replace("  ", " ")))
        first = m.group * per_frame + 1
        messages.append(Message(m.frame_id, m.name, layout.frame_bytes, sigs, senders=[sender],
                                is_extended_frame=layout.extended, is_fd=layout.fd,
                                comment=f"crankpress results: cylinder {m.cylinder}, figures {first} .. "
                                        f"{first + len(m.signals) - 1} of {len(layout.figures)}, once per cycle"))
    return Database(messages=messages, nodes=[Node(sender)], version="crankpress results")


def results_dbc(*, base_id: int = DEFAULT_BASE_ID, fd: bool = False, extended: bool = False) -> str:
    """The DBC text of :func:`results_layout` (needs cantools: :data:`DBC_EXTRA_HINT`), with ``\\n`` line ends."""
    text = results_database(results_layout(base_id=base_id, fd=fd, extended=extended)).as_dbc_string()
    return text.replace("\r\n", "\n")


def shipped_dbc_path() -> Path:
    """The DBC shipped in the package: :func:`results_dbc` of the defaults."""
    return Path(str(resources.files(__package__).joinpath(SHIPPED_DBC)))


def _raw(value: float, e: FigureEncoding) -> tuple[int, bool]:
    """The raw value of ``value`` and whether it lay beyond the range (then the range's end is sent)."""
    if math.isnan(value):
        return INVALID_RAW, False
    if not math.isfinite(value):
        return (MAX_RAW if value > 0 else 0), True
    raw = round((value - e.offset) / e.scale_per_bit)
    return min(max(raw, 0), MAX_RAW), not 0 <= raw <= MAX_RAW


@dataclass(frozen=True)
class Frame:
    """One frame to send: identifier, payload and the time it belongs to (s of the recording)."""

    frame_id: int
    data: bytes
    time_s: float


#: Cycles a cycle is held for a cylinder that neither delivered it nor reported it skipped: it
#: is sent once a block this many cycles newer arrived. (The chain hands on a cylinder's cycle
#: up to two cycles after another cylinder's newer ones: blocks of several cylinders end at
#: different angles; every cycle it does not deliver it reports as a ``skipped_cycle`` marker.)
HOLD_CYCLES = 8


class ResultsEncoder:
    """Frames of a stream of :class:`~crankpress.recording.blocks.CycleMetrics` blocks by a :class:`ResultsLayout`.

    The chain hands on the cylinders' cycles as each is complete, not in cycle order (cylinder
    1's cycle 3 may come before cylinder 2's cycle 1); the encoder sends them in cycle order,
    cylinders ascending within a cycle, followed by a status frame. A cycle goes out when every
    indicated cylinder delivered it, a later one or a ``skipped_cycle`` marker of it (fed like
    the blocks), else when a block :data:`HOLD_CYCLES` cycles newer arrived; a block of a cycle
    already sent goes out at once.
    :meth:`start` gives the first status frame, :meth:`feed` the frames a block completes,
    :meth:`end` the rest and the last status. A block of a cylinder the layout has no messages
    for gives a :class:`ResultsCanError`.

    Parameters
    ----------
    layout : ResultsLayout
    cylinders : int
        The engine's cylinders (in the status message).
    indicated : sequence of int, optional
        The cylinders whose results come (default all).
    """

    def __init__(self, layout: ResultsLayout, cylinders: int, indicated: Sequence[int] | None = None) -> None:
        if not 1 <= cylinders <= MAX_CYLINDERS:
            raise ResultsCanError(f"--results-can: the results layout has messages for 1 .. {MAX_CYLINDERS} "
                                  f"cylinders, the engine has {cylinders}")
        self.layout, self.cylinders = layout, cylinders
        self.indicated = tuple(indicated) if indicated else tuple(range(1, cylinders + 1))
        self._counter = 0
        self._pad = layout.frame_bytes - HEADER_BYTES
        self._messages = {c: [(msg.frame_id, [(s.figure, s.encoding) for s in msg.signals],
                               struct.Struct(f"<{len(msg.signals)}H"))
                              for msg in layout.cylinder_messages(c)] for c in range(1, MAX_CYLINDERS + 1)}
        self._held: dict[int, list[CycleMetrics]] = {}  # cycle -> its blocks not yet sent
        self._latest: dict[int, int] = {}  # cylinder -> the newest cycle it delivered
        self._sent: int | None = None  # the newest cycle sent
        self._time_s = 0.0  # the time of the newest block sent
        #: figures encoded beyond their range (sent as its end, their message flagged BEYOND_RANGE_FLAG)
        self.beyond_range = 0
        #: the first of them: (cycle, cylinder, figure, value)
        self.first_beyond: tuple[int, int, str, float] | None = None

    def cycle_frames(self, m: CycleMetrics) -> list[Frame]:
        """The figure frames of one cylinder's cycle, in identifier order."""
        msgs = self._messages.get(m.cylinder)
        if not msgs:
            raise ResultsCanError(f"cylinder {m.cylinder}: the results layout has messages for cylinders "
                                  f"1 .. {MAX_CYLINDERS}")
        out = []
        for frame_id, signals, packer in msgs:
            raws, beyond = [], False
            for name, e in signals:
                value = float(getattr(m, name))
                raw, outside = _raw(value, e)
                raws.append(raw)
                if outside:
                    beyond = True
                    self.beyond_range += 1
                    self.first_beyond = self.first_beyond or (m.cycle, m.cylinder, name, value)
            head = bytes((m.cycle % 256, (int(m.flags) & 0xFF) | (BEYOND_RANGE_FLAG if beyond else 0)))
            body = packer.pack(*raws)
            out.append(Frame(frame_id, head + body + b"\x00" * (self._pad - len(body)), m.time_s))
        return out

    def beyond_range_line(self) -> str | None:
        """What was sent beyond its range (None: nothing), for the command's report."""
        if not self.beyond_range or self.first_beyond is None:
            return None
        cycle, cylinder, name, value = self.first_beyond
        e = figure_encoding(name)
        side = f"> {e.maximum:g}" if value > e.maximum else f"< {e.minimum:g}"
        return (f"{self.beyond_range} figure{'s' if self.beyond_range != 1 else ''} beyond the DBC's range sent as "
                f"its end, their messages flagged 0x{BEYOND_RANGE_FLAG:X} (first: cycle {cycle} cylinder {cylinder} "
                f"{name} = {value:g} {side} {e.unit})".replace("  ", " ").replace(" )", ")"))

    def status_frame(self, state: int, last_cycle: int | None, time_s: float) -> Frame:
        """The status message; ``last_cycle`` None: no cycle complete yet."""
        last = 0xFFFFFFFF if last_cycle is None else last_cycle % 0xFFFFFFFF
        data = struct.pack("<BBIBB", self._counter % 256, state, last, self.cylinders, len(self.layout.figures))
        self._counter += 1
        return Frame(self.layout.status_id, data, time_s)

    def start(self, time_s: float = 0.0) -> Frame:
        """The status frame before the first cycle."""
        return self.status_frame(0, None, time_s)

    def _release(self, cycles: Iterable[int]) -> list[Frame]:
        out: list[Frame] = []
        for k in cycles:
            blocks = sorted(self._held.pop(k), key=lambda b: b.cylinder)
            for b in blocks:
                out += self.cycle_frames(b)
            self._sent = k if self._sent is None else max(self._sent, k)
            self._time_s = max(self._time_s, blocks[-1].time_s)
            out.append(self.status_frame(1, self._sent, self._time_s))
        return out

    def feed(self, block: object) -> list[Frame]:
        """The frames one derived block completes (none for other blocks than ``CycleMetrics``)."""
        from ..recording.blocks import SKIPPED_CYCLE, CycleMetrics, Marker

        if isinstance(block, Marker) and block.kind == SKIPPED_CYCLE:
            return self._skipped(block)
        if not isinstance(block, CycleMetrics):
            return []
        if self._sent is not None and block.cycle <= self._sent:  # late: its cycle went out already
            self._time_s = max(self._time_s, block.time_s)
            return self.cycle_frames(block)
        self._held.setdefault(block.cycle, []).append(block)
        self._seen(block.cylinder, block.cycle)
        return self._ready()

    def _seen(self, cylinder: int, cycle: int) -> None:
        self._latest[cylinder] = max(self._latest.get(cylinder, cycle), cycle)

    def _skipped(self, marker: Marker) -> list[Frame]:
        try:
            cycle, cylinder = int(marker.extra["cycle"]), int(marker.extra.get("cylinder", 0))
        except (KeyError, ValueError):
            return []
        for c in (self.indicated if cylinder == 0 else (cylinder,)):  # 0: the whole engine cycle
            self._seen(c, cycle)
        return self._ready()

    def _ready(self) -> list[Frame]:
        if not self._held:
            return []
        done = min(self._latest.get(c, -1) for c in self.indicated)
        newest = max(self._latest.values())
        return self._release(sorted(k for k in self._held if k <= done or k <= newest - HOLD_CYCLES))

    def release_before(self, cycle: int) -> list[Frame]:
        """The frames of the cycles held that are older than ``cycle`` (known complete)."""
        return self._release(sorted(k for k in self._held if k < cycle))

    def end(self) -> list[Frame]:
        """The cycles still held and the status frame after the last one."""
        out = self._release(sorted(self._held))
        return out + [self.status_frame(2, self._sent, self._time_s)]


def results_frames(encoder: ResultsEncoder, blocks: Iterable[object], *, start: bool = True) -> Iterator[Frame]:
    """Every frame of a processed file's derived blocks: :meth:`~ResultsEncoder.start` (stamped
    with the first cycle's time; ``start=False``: sent already), the cycles,
    :meth:`~ResultsEncoder.end`. The file holds them all, so they are taken in cycle order and
    each cycle goes out at the first block of the next: the frames a live run sends, in the same order."""
    from ..recording.blocks import CycleMetrics

    metrics = sorted((b for b in blocks if isinstance(b, CycleMetrics)), key=lambda b: (b.cycle, b.cylinder))
    if start:
        yield encoder.start(metrics[0].time_s if metrics else 0.0)
    for b in metrics:
        yield from encoder.release_before(b.cycle)
        yield from encoder.feed(b)
    yield from encoder.end()


@dataclass(frozen=True)
class BusSpec:
    """A python-can bus named on the command line: ``INTERFACE:CHANNEL``."""

    interface: str
    channel: str


def parse_bus(text: str) -> BusSpec:
    """``"socketcan:can0"`` -> BusSpec("socketcan", "can0") (the channel may hold ``:``)."""
    interface, sep, channel = str(text).partition(":")
    if not sep or not interface or not channel:
        raise ValueError(f"{text!r}: must be INTERFACE:CHANNEL, e.g. socketcan:can0, pcan:PCAN_USBBUS1, "
                         "virtual:results")
    return BusSpec(interface, channel)


def open_results_bus(spec: BusSpec, *, option: str = "--results-can", fd: bool = False, bitrate: int | None = None,
                     data_bitrate: int | None = None) -> Any:
    """The python-can bus of ``spec``; a failure is a :class:`ResultsCanError` naming ``option``."""
    import can

    kwargs: dict[str, Any] = {}
    if bitrate:
        kwargs["bitrate"] = bitrate
    if data_bitrate:
        kwargs["data_bitrate"] = data_bitrate
    if fd:
        kwargs["fd"] = True
    try:
        return can.Bus(interface=spec.interface, channel=spec.channel, **kwargs)
    except (can.CanError, ImportError, OSError, ValueError, TypeError, NotImplementedError) as exc:
        raise ResultsCanError(
            f"{option} {spec.interface}:{spec.channel}: cannot open the bus: {exc}; check that the driver is "
            "installed and the device connected, or choose another INTERFACE:CHANNEL (`python -m can.logger "
            "--help` lists the interfaces python-can knows)") from None


class ResultsCanSink:
    """A :class:`~crankpress.process.pipeline.LivePipeline` sink sending every cycle's results.

    Call it with every derived block (other blocks than ``CycleMetrics`` are ignored); a
    status frame follows each complete cycle. :meth:`close` sends the last status and shuts
    the bus down. A frame the bus refuses is counted in :attr:`dropped` (with the first
    error in :attr:`error`), never raised: the recording and its processing go on.

    Parameters
    ----------
    bus : can.BusABC
        An open bus (:func:`open_results_bus`); the sink owns it from now on.
    encoder : ResultsEncoder
    send_timeout_s : float
        How long one send may wait for room in the interface's queue.
    """

    def __init__(self, bus: Any, encoder: ResultsEncoder, *, send_timeout_s: float = 0.05) -> None:
        self.bus, self.encoder, self.send_timeout_s = bus, encoder, send_timeout_s
        self.sent = 0
        self.dropped = 0
        self.error: str | None = None
        self.send(encoder.start())

    def send(self, frame: Frame) -> None:
        """Send one frame (a refusal counted in :attr:`dropped`)."""
        import can

        layout = self.encoder.layout
        msg = can.Message(arbitration_id=frame.frame_id, data=frame.data, is_extended_id=layout.extended,
                          is_fd=layout.fd, bitrate_switch=layout.fd)
        try:
            self.bus.send(msg, timeout=self.send_timeout_s)
            self.sent += 1
        except (can.CanError, OSError) as exc:
            self.dropped += 1
            self.error = self.error or str(exc)

    def __call__(self, block: object) -> None:
        for frame in self.encoder.feed(block):
            self.send(frame)

    def close(self, *, end: bool = True) -> None:
        """Send the cycles still held and the end's status (``end``), and shut the bus down."""
        if self.bus is None:
            return
        for frame in self.encoder.end() if end else ():
            self.send(frame)
        bus, self.bus = self.bus, None
        bus.shutdown()

    def summary(self) -> str:
        """One line on what was sent (and dropped)."""
        line = f"results CAN: {self.sent} frames sent"
        if self.dropped:
            line += f", {self.dropped} refused by the bus (first: {self.error})"
        beyond = self.encoder.beyond_range_line()
        return line + (f"; {beyond}" if beyond else "")


#: The CAN logs :func:`write_results_log` writes: file suffix -> python-can's writer class.
LOG_WRITERS = {".asc": "ASCWriter", ".blf": "BLFWriter", ".log": "CanutilsLogWriter", ".trc": "TRCWriter",
               ".csv": "CSVWriter"}


def _log_writer(suffix: str) -> Any:
    """python-can's log writer of ``suffix`` (``can.Logger`` picks it by the file name, which the
    temporary file of an atomic output does not end in)."""
    import can

    if suffix.lower() not in LOG_WRITERS:
        raise ResultsCanError(f"a CAN log is one of {', '.join(LOG_WRITERS)} (python-can's writers), not {suffix!r}")
    return getattr(can, LOG_WRITERS[suffix.lower()])


def write_results_log(blocks: Iterable[object], path: str | Path, layout: ResultsLayout, cylinders: int, *,
                      indicated: Sequence[int] | None = None, suffix: str | None = None,
                      encoder: ResultsEncoder | None = None) -> int:
    """Write the results frames of ``blocks`` (a processed file's derived blocks) to the CAN log
    ``path``, each at its cycle's time (s of the recording); returns the frames written.

    ``indicated``: the cylinders whose results the blocks hold (default all); ``suffix`` (default
    ``path``'s) chooses python-can's writer: .asc, .blf, .log, .trc, .csv. ``encoder``: the
    :class:`ResultsEncoder` to use (default a new one of ``layout``), whose ``beyond_range`` then counts
    the figures beyond their range.
    """
    import can

    writer = _log_writer(suffix or Path(path).suffix)
    encoder = encoder if encoder is not None else ResultsEncoder(layout, cylinders, indicated)
    n = 0
    with writer(str(path)) as log:
        for f in results_frames(encoder, blocks):
            log.on_message_received(can.Message(timestamp=f.time_s, arbitration_id=f.frame_id, data=f.data,
                                                is_extended_id=layout.extended, is_fd=layout.fd,
                                                bitrate_switch=layout.fd))
            n += 1
    return n
