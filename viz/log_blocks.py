"""Log typed blocks (raw, truth, derived) to Rerun in bulk: one ``send_columns`` per series.

:class:`BlockLogger` is a listener ``f(block)`` for the recorder, the live pipeline and
playback. Each block becomes a few ``send_columns`` calls (one per series, every sample
of the block at once); per-cycle values are buffered and sent a few cycles at a time.
Entity paths and timelines are in :mod:`crankpress.viz.paths` and docs/viewer.md.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable

import numpy as np
import rerun as rr
from numpy.typing import ArrayLike

from ..recording import blocks as B
from . import paths as P
from .blueprint import series_style
from .log_combustion import CombustionLogger, CombustionRules

#: Angle advanced by one edge of each encoder train, deg.
DEG_PER_EDGE = {"deg": 1.0, "rev": 360.0}


def whole_degrees(theta_deg: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
    """Crank angles as the ``crank_angle`` timeline's whole degrees.

    Returns ``(seq, keep)``: ``seq`` int64 of the samples kept, ``keep`` a boolean mask
    of them, or ``None`` when every sample is on a whole degree (the normal 1-deg grid).
    Samples between whole degrees are not logged on this timeline (1 deg resolution).
    """
    theta = np.asarray(theta_deg, dtype=np.float64)
    if theta.size and theta[0] == int(theta[0]):  # the usual 1-deg grid starting on a whole degree
        seq = np.arange(int(theta[0]), int(theta[0]) + theta.size, dtype=np.int64)
        if np.array_equal(theta, seq):
            return seq, None
    seq = np.rint(theta)
    on_grid = np.abs(theta - seq) < 1e-6
    if on_grid.all():
        return seq.astype(np.int64), None
    return seq[on_grid].astype(np.int64), on_grid


def send_scalars(rec: rr.RecordingStream, path: str, values: ArrayLike, *, time_s: ArrayLike | None = None,
                 crank_angle: ArrayLike | None = None, cycle: ArrayLike | None = None,
                 epoch: ArrayLike | None = None) -> None:
    """One ``send_columns`` of the scalars ``values`` (n,) at ``path`` on the given timelines.

    ``time_s`` float seconds (duration timeline ``time``); ``crank_angle`` whole degrees;
    ``cycle`` / ``epoch`` integers; each (n,) or omitted.
    """
    values = np.asarray(values, dtype=np.float64)
    indexes = []
    if time_s is not None:
        indexes.append(rr.TimeColumn(P.TIME, duration=np.asarray(time_s, dtype=np.float64)))
    for name, seq in ((P.CRANK_ANGLE, crank_angle), (P.CYCLE, cycle), (P.EPOCH, epoch)):
        if seq is not None:
            indexes.append(rr.TimeColumn(name, sequence=np.asarray(seq, dtype=np.int64)))
    rec.send_columns(path, indexes=indexes, columns=rr.Scalars.columns(scalars=values))


class CrankSpan:
    """What was logged on the ``crank_angle`` timeline: where it starts, where the first complete cycle starts.

    Attributes
    ----------
    start_deg : int or None
        The smallest crank angle logged (where a viewer opens the recording), whole degrees.
    first_cycle_deg : int or None
        The start of the earliest complete cycle logged (a pressure block's first angle).
    """

    def __init__(self) -> None:
        self.start_deg: int | None = None
        self.first_cycle_deg: int | None = None

    def add(self, angle_deg: ArrayLike, *, cycle: bool = False) -> None:
        """Take in the crank angles of one series; ``cycle``: they are one complete cycle."""
        a = np.asarray(angle_deg)
        if a.size == 0:
            return
        lo = int(a.min())
        self.start_deg = lo if self.start_deg is None else min(self.start_deg, lo)
        if cycle:
            self.first_cycle_deg = lo if self.first_cycle_deg is None else min(self.first_cycle_deg, lo)


class Styler:
    """Logs each path's :func:`~crankpress.viz.blueprint.series_style` once (static)."""

    def __init__(self, rec: rr.RecordingStream) -> None:
        self.rec = rec
        self.done: set[str] = set()

    def __call__(self, path: str) -> None:
        if path in self.done:
            return
        self.done.add(path)
        style = series_style(path)
        if style is not None:
            self.rec.log(path, style, static=True)


class _Pending:
    """Series buffered per path (values and timelines as lists of arrays), sent by :meth:`flush`."""

    def __init__(self) -> None:
        self.series: dict[str, tuple[list, dict]] = {}
        self.scalars: dict[str, tuple[list, dict]] = {}

    def add_scalar(self, path: str, value: float, indexes: dict) -> None:
        """One value (per-cycle figures): kept as Python numbers until the flush."""
        vals, idx = self.scalars.setdefault(path, ([], {k: [] for k in indexes}))
        vals.append(value)
        for name, column in idx.items():
            column.append(indexes[name])

    def add(self, path: str, values: ArrayLike, indexes: dict) -> None:
        vals, idx = self.series.setdefault(path, ([], {k: [] for k, v in indexes.items() if v is not None}))
        vals.append(np.asarray(values, dtype=np.float64))
        for name, column in idx.items():
            column.append(np.asarray(indexes[name]))

    def flush(self, rec: rr.RecordingStream, style: Callable[[str], None]) -> None:
        series, self.series = self.series, {}
        for path, (vals, idx) in series.items():
            style(path)
            send_scalars(rec, path, np.concatenate(vals), **{k: np.concatenate(v) for k, v in idx.items()})
        scalars, self.scalars = self.scalars, {}
        for path, (vals, idx) in scalars.items():
            style(path)
            send_scalars(rec, path, np.array(vals, dtype=np.float64), **{k: np.array(v) for k, v in idx.items()})


class _Counter:
    """Unwrapping state of one encoder train."""

    __slots__ = ("next_edge", "last_raw", "abs_ticks", "t0_s", "abs0")
    next_edge: int | None
    last_raw: int
    abs_ticks: int
    t0_s: float
    abs0: int

    def __init__(self) -> None:
        self.next_edge = None


class BlockLogger:
    """A listener that logs every block it is fed to ``rec``.

    Parameters
    ----------
    rec : rerun.RecordingStream
        An explicit stream (never the global one).
    include_truth : bool
        Also log the simulator's ``/truth/...`` blocks (for evaluation; off by default).
    adc_stride : int
        Log every ``adc_stride``-th ADC row (1 = every sample, as acquired).
    trigger_angle_deg : float
        Convention-frame angle of the start trigger (recording metadata
        ``trigger_angle_deg``), for the raw encoder's ``crank_angle``.
    batch_s : float
        Series are buffered and sent together once blocks span this many seconds of
        acquisition (and on :meth:`flush`): fewer, larger ``send_columns`` calls.
        0 sends every block at once.
    raw_kinematics : bool
        Also log the unfiltered speed and acceleration (``*_raw``).
    cylinders : sequence of int, optional
        The engine cylinder (1-based) of each column of ``CylinderPressure`` (a processed
        file's ``provenance.indicated_cylinders``: with partial indication not 1..n);
        None = 1..n.
    compact : bool
        Log the angle-grid series (kinematics, pressures) on ``crank_angle`` only, not
        also on ``time`` / ``cycle``; of the pressures only the merged trace, of the per-cycle
        figures only Pmax, its angle, net IMEP and MFB50: the live view beside processing
        (``crankpress view`` of the processed file shows everything).
    combustion : CombustionRules, optional
        Also log the combustion views (:mod:`crankpress.viz.log_combustion`) with the chain's
        rules; None: not (:meth:`set_combustion` adds them later).

    Attributes
    ----------
    span : CrankSpan
        Where what was logged on ``crank_angle`` starts, and its first complete cycle
        (for :meth:`crankpress.viz.stream.Viewer.open_on_first_cycle`).

    Examples
    --------
    >>> rec = rr.RecordingStream("crankpress")
    >>> sink = rec.memory_recording()                # or rec.save("run.rrd"), rec.connect_grpc(url)
    >>> log = BlockLogger(rec)
    >>> for block in [B.Setpoint(0.0, 1000.0, 10.0)]:  # the recorder's, pipeline's or a file's blocks
    ...     log(block)
    >>> log.flush()                                  # sends what is buffered, styles each new path
    >>> sorted(log.style.done)
    ['/testbed/setpoint/load_nm', '/testbed/setpoint/speed_rpm']
    >>> rec.flush(); rrd = sink.drain_as_bytes()     # the .rrd bytes
    >>> rrd.startswith(b"RRF")                      # an RRD stream
    True
    """

    def __init__(self, rec: rr.RecordingStream, *, include_truth: bool = False, adc_stride: int = 1,
                 trigger_angle_deg: float = 0.0, batch_s: float = 0.5, raw_kinematics: bool = True,
                 compact: bool = False, cylinders: Iterable[int] | None = None,
                 combustion: CombustionRules | None = None) -> None:
        if adc_stride < 1:
            raise ValueError(f"adc_stride must be >= 1, got {adc_stride}")
        self.rec = rec
        self.cylinders = tuple(int(c) for c in cylinders) if cylinders else None
        self.include_truth = include_truth
        self.adc_stride = int(adc_stride)
        self.trigger_angle_deg = float(trigger_angle_deg)
        self.batch_s = float(batch_s)
        self.raw_kinematics = bool(raw_kinematics)
        self.compact = bool(compact)
        self.style = Styler(rec)
        self.span = CrankSpan()
        self._pending = _Pending()
        self._flushed_at_s: float | None = None
        self._counters: dict[str, _Counter] = {}
        self._teeth_next: dict[str, tuple[int, int]] = {}  # wheel -> (next tooth number, its predecessor's ticks)
        self._handlers: dict[type, Callable] = {
            B.CounterBlock: self._counter, B.ToothBlock: self._teeth, B.AnalogBlock: self._analog,
            B.Setpoint: self._setpoint,
            B.Marker: self._marker, B.Kinematics: self._kinematics, B.CylinderPressure: self._pressure,
            B.MergedPressure: self._merged, B.CycleMetrics: self._cycle_metrics,
        }
        self.combustion: CombustionLogger | None = None
        if combustion is not None:
            self.set_combustion(combustion)
        if include_truth:
            self._handlers.update({B.TruthKinematics: self._truth_kinematics,
                                   B.TruthPressure: self._truth_pressure, B.TruthCycle: self._truth_cycle})

    def __call__(self, block: B.Block) -> None:
        """Log one block (blocks of other types are ignored)."""
        handler = self._handlers.get(type(block))
        if handler is None:
            return
        handler(block)
        if self.combustion is not None and isinstance(block, (B.CylinderPressure, B.CycleMetrics)):
            self.combustion(block)
        if self._flushed_at_s is None:
            self._flushed_at_s = block.time_s
        if block.time_s - self._flushed_at_s >= self.batch_s:
            self.flush()
            self._flushed_at_s = block.time_s

    def set_combustion(self, rules: CombustionRules) -> None:
        """Log the combustion views from now on, with the chain's ``rules``."""
        self.combustion = CombustionLogger(self.rec, rules, self._send, self.cylinders)

    def flush(self) -> None:
        """Send everything buffered."""
        self._pending.flush(self.rec, self.style)
        if self.combustion is not None:
            self.combustion.flush()

    def _send(self, path: str, values: ArrayLike, *, cycle_start: bool = False, **indexes: ArrayLike | None) -> None:
        """Buffer one series; ``cycle_start``: its crank angles are one complete cycle (a pressure block)."""
        if indexes.get("crank_angle") is not None:
            self.span.add(indexes["crank_angle"], cycle=cycle_start)  # type: ignore[arg-type]
        self._pending.add(path, values, indexes)

    # -- raw -----------------------------------------------------------------------
    def _counter(self, b: B.CounterBlock) -> None:
        n = len(b)
        if n == 0:
            return
        st = self._counters.setdefault(b.channel, _Counter())
        raw = b.ticks.astype(np.int64)
        if b.kind == B.CounterKind.PERIOD:
            periods = raw
            fresh = st.next_edge != b.first_edge
            if fresh:
                st.abs_ticks, st.abs0, st.t0_s = 0, 0, b.time_s
            edge_ticks = st.abs_ticks + np.cumsum(periods)
            st.abs_ticks = int(edge_ticks[-1])
            edge_index = b.first_edge + np.arange(n)
        else:
            modulus = np.int64(1) << np.int64(b.bits)
            if st.next_edge == b.first_edge:
                periods = np.diff(raw, prepend=st.last_raw) % modulus
                edge_ticks = st.abs_ticks + np.cumsum(periods)
                edge_index = b.first_edge + np.arange(n)
            else:  # first block of the train, or after lost data: a new time reference
                periods = np.diff(raw) % modulus
                st.abs0, st.t0_s = 0, b.time_s
                edge_ticks = np.cumsum(periods)
                edge_index = b.first_edge + 1 + np.arange(n - 1)
            st.last_raw = int(raw[-1])
            st.abs_ticks = int(edge_ticks[-1]) if len(edge_ticks) else 0
        st.next_edge = b.first_edge + n
        if len(periods) == 0:
            return
        t_s = st.t0_s + (edge_ticks - st.abs0) / b.timebase_hz
        deg = DEG_PER_EDGE.get(b.channel)
        angle = None
        if deg is not None:
            angle, keep = whole_degrees(self.trigger_angle_deg + edge_index * deg)
            if keep is not None:  # pragma: no cover - whole-degree trains only
                periods, t_s = periods[keep], t_s[keep]
        self._send(P.raw_encoder_period(b.channel), periods, time_s=t_s, crank_angle=angle)

    def _teeth(self, b: B.ToothBlock) -> None:
        """The periods between consecutive teeth, in timer ticks as latched (unwrapped modulo the timer's
        width), at each tooth's time; the first tooth of a train (or after lost teeth) has none."""
        n = len(b.ticks)
        if n == 0:
            return
        modulus = np.int64(1) << np.int64(b.bits)
        raw = b.ticks.astype(np.int64)
        since_first = np.concatenate(([0], np.cumsum(np.diff(raw) % modulus)))
        t_s = b.time_s + since_first / b.timer_hz
        following, last_raw = self._teeth_next.get(b.channel, (None, 0))
        if following == b.first_tooth:
            periods = np.diff(raw, prepend=last_raw) % modulus
        else:
            periods, t_s = np.diff(raw) % modulus, t_s[1:]
        self._teeth_next[b.channel] = (b.first_tooth + n, int(raw[-1]))
        if len(periods):
            self._send(P.raw_tooth_period(b.channel), periods, time_s=t_s)

    def _analog(self, b: B.AnalogBlock) -> None:
        rows = np.arange(0, len(b), self.adc_stride)
        if len(rows) == 0:
            return
        t_s = (b.first_sample + rows) / b.sample_rate_hz
        codes = b.codes if self.adc_stride == 1 else b.codes[rows]
        for i, ch in enumerate(b.channels):
            volts = codes[:, i].astype(np.float64) * ch.volts_per_code + ch.volts_offset
            self._send(P.raw_adc(ch.name, ch.unit), volts * ch.unit_per_volt + ch.unit_offset, time_s=t_s)

    def _setpoint(self, b: B.Setpoint) -> None:
        for field in ("speed_rpm", "load_nm"):
            self._send(f"{P.SETPOINT}/{field}", [getattr(b, field)], time_s=[b.time_s])

    def _marker(self, b: B.Marker) -> None:
        text = f"{b.kind}: {b.detail}" + (f" ({b.topic})" if b.topic else "")
        self.flush()  # keep the order of what is shown
        self.rec.set_time(P.TIME, duration=float(b.time_s))
        self.rec.log(P.EVENTS, rr.TextLog(text, level="WARN"))
        self.rec.reset_time()

    # -- derived -------------------------------------------------------------------
    def _kinematics(self, b: B.Kinematics) -> None:
        n = len(b)
        if n == 0:
            return
        angle, keep = whole_degrees((b.first_index + np.arange(n)) * b.step_deg + b.frame_offset_deg)
        pick = (lambda x: x) if keep is None else (lambda x: np.asarray(x)[keep])
        t_s = pick(b.t_s)
        series = [(P.KIN_OMEGA, b.omega_rad_s), (P.KIN_ALPHA, b.alpha_rad_s2)]
        if self.raw_kinematics:
            series += [(P.KIN_OMEGA_RAW, b.omega_raw_rad_s), (P.KIN_ALPHA_RAW, b.alpha_raw_rad_s2)]
        for path, values in series:
            self._send(path, pick(values), time_s=None if self.compact else t_s, crank_angle=angle)

    def _grid(self, theta0_deg: float, step_deg: float, n: int) -> tuple:
        return whole_degrees(theta0_deg + np.arange(n) * step_deg)

    def _pressure(self, b: B.CylinderPressure) -> None:
        if self.compact:  # the merged trace shows the firing cylinder; `crankpress view` shows all
            return
        p = np.asarray(b.pressure_bar)
        angle, keep = self._grid(b.theta0_deg, b.step_deg, p.shape[0])
        if keep is not None:
            p = p[keep]
        cycle = None if self.compact else np.full(len(angle), b.cycle, dtype=np.int64)
        names = self.cylinders if self.cylinders and len(self.cylinders) == p.shape[1] else range(1, p.shape[1] + 1)
        for c, cyl in enumerate(names):
            self._send(P.cylinder_pressure(cyl), p[:, c], crank_angle=angle, cycle=cycle, cycle_start=True)

    def _merged(self, b: B.MergedPressure) -> None:
        p = np.asarray(b.pressure_bar)
        angle, keep = self._grid(b.theta0_deg, b.step_deg, p.shape[0])
        if keep is not None:
            p = p[keep]
        cycle = None if self.compact else np.full(len(angle), b.cycle, dtype=np.int64)
        self._send(P.PRESSURE_MERGED, p, crank_angle=angle, cycle=cycle, cycle_start=True)

    def _cycle_metrics(self, b: B.CycleMetrics) -> None:
        root = P.CYCLES if b.source == "measured" else f"{P.MODEL_CYCLES}/{b.source}"
        indexes = {"time_s": b.time_s, "crank_angle": int(round(b.firing_tdc_deg)), "cycle": b.cycle}
        self.span.add([indexes["crank_angle"]])
        add = self._pending.add_scalar
        for field in (P.CYCLE_FIELDS_COMPACT if self.compact else P.CYCLE_FIELDS):
            add(P.cycle_metric(b.cylinder, field, root), getattr(b, field), indexes)
        half = b.pmax_band_bar
        if b.source != "measured" and np.isfinite(half) and np.isfinite(b.pmax_bar):  # the error bar
            for leaf, value in zip(P.BAND_LEAVES, (b.pmax_bar, b.pmax_bar + half, b.pmax_bar - half), strict=True):
                add(P.band_series(b.cylinder, leaf), value, indexes)

    # -- simulator truth (opt-in) --------------------------------------------------
    def _truth_kinematics(self, b: B.TruthKinematics) -> None:
        angle, keep = self._grid(b.theta0_deg, b.step_deg, len(b))
        pick = (lambda x: x) if keep is None else (lambda x: np.asarray(x)[keep])
        for path, values in ((P.TRUTH_OMEGA, b.omega_rad_s), (P.TRUTH_ALPHA, b.alpha_rad_s2)):
            self._send(path, pick(values), time_s=pick(b.t_s), crank_angle=angle)

    def _truth_pressure(self, b: B.TruthPressure) -> None:
        p = np.asarray(b.pressure_bar, dtype=np.float64)
        angle, keep = self._grid(b.theta0_deg, b.step_deg, p.shape[0])
        if keep is not None:
            p = p[keep]
        for c in range(p.shape[1]):
            self._send(f"{P.TRUTH_PRESSURE}/cyl{c + 1}_bar", p[:, c], crank_angle=angle)

    def _truth_cycle(self, b: B.TruthCycle) -> None:
        angle = int(np.rint(b.firing_tdc_deg))
        for field in ("pmax_bar", "theta_pmax_deg", "imep_net_bar"):
            self._send(P.cycle_metric(b.cylinder, field, P.TRUTH_CYCLES), [getattr(b, field)],
                       time_s=[b.time_s], crank_angle=[angle], cycle=[b.cycle])


def test_point_title(test_point: dict) -> str:
    """``1200 rpm, 15 Nm`` from a ``test_point`` metadata section (``?`` for what it does not say)."""
    tp = test_point or {}
    if tp.get("mode") == "coast_down":
        return "coast-down"
    speed, load = tp.get("speed_rpm"), tp.get("load_nm")
    return f"{'?' if speed is None else format(speed, 'g')} rpm, {'?' if load is None else format(load, 'g')} Nm"


def provenance_markdown(metadata: dict | None = None, *, source: str | None = None, extra: dict | None = None) -> str:
    """The text panel: test point and where the data came from (pure).

    Parameters
    ----------
    metadata : dict
        Recording metadata sections (``test_point``, ``source``, ``seed``, ``engine``, ...).
    source : str, optional
        The recording file the view was made from.
    extra : dict, optional
        More provenance lines, e.g. ``{"encoder calibration": "encoder.json", "model": "narx.npz"}``.
    """
    metadata = metadata or {}
    tp = metadata.get("test_point") or {}
    lines = [f"## Test point: {test_point_title(tp)}", ""]
    lines += [f"- **{k}**: {v}" for k, v in tp.items()] or ["- (not known)"]
    lines += ["", "## Provenance", ""]
    if source:
        lines.append(f"- **recording**: `{source}`")
    src = metadata.get("source")
    if src:
        lines.append(f"- **source**: {src.get('name', src) if isinstance(src, dict) else src}")
    for key in ("seed", "trigger_angle_deg", "format_version"):
        if key in metadata:
            lines.append(f"- **{key}**: {metadata[key]}")
    engine = metadata.get("engine") or {}
    if isinstance(engine, dict) and engine:
        brief = ", ".join(f"{k}={v}" for k, v in engine.items() if not isinstance(v, (dict, list)))
        lines.append(f"- **engine**: {brief}")
    for key, value in (extra or {}).items():
        lines.append(f"- **{key}**: {value}")
    return "\n".join(lines) + "\n"


def log_provenance(rec: rr.RecordingStream, text: str) -> None:
    """Log the markdown ``text`` to ``/provenance`` (static)."""
    rec.log(P.PROVENANCE, rr.TextDocument(text, media_type=rr.MediaType.MARKDOWN), static=True)
