"""The data of the cycles stage (:mod:`.cycles`): its settings, its state, the cycle
records it produces and the trigger-frame sample buffers it cuts them from.

A :class:`GridBuffer` is an append-only, channel-major store of one grid (fine or
low-passed) shared between successive states without copying; :func:`put_trace` appends
a pressure stretch, :func:`adopt_fine_store` refers to the pressure stage's own fine
store instead, :func:`trim_before` drops rows no pending cycle needs.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numba
import numpy as np

from ..conventions import FIRING_TDC_DEG
from ..engine import EngineGeometry
from ..engine_description import PEGGING_METHODS
from .pressure import AngleTrace, FineStore
from .state import evolve


@dataclass(frozen=True)
class CyclesConfig:
    """Settings of segmentation and pegging.

    Parameters
    ----------
    firing_tdc_deg : tuple of float
        Firing TDC of each cylinder in the cycle (ascending, the first 0), deg.
    peg_half_width_deg : float
        Half-width of the averaging window around each intake BDC, deg.
    min_contrast_bar : float
        Least mean firing-minus-gas-exchange pressure per cylinder for the TDC decision.
    phase_deg : float or None
        Force the trigger phase (0 or 360) instead of detecting it.
    phase_from : {"pressure", "cam"}
        Who decides the phase when ``phase_deg`` is None: the pressure (:mod:`.phase`), or a
        cam signal (:mod:`.cam`): the stage then waits until the chain sets ``phase_deg``.
    cylinders : tuple of int or None
        Engine cylinders (1-based) of the pressure columns, in column order: the indicated
        ones (e.g. ``(1, 3)``); None = every cylinder of ``firing_tdc_deg``.
    pegging_method : {"auto", "manifold", "polytropic", "two_point", "fixed", "exhaust", "absolute", "none"}
        How the piezo offsets are found (:mod:`.pegging`): two-BDC pegging on the manifold
        pressure, a polytropic fit on compression, the polytropic two-point method at the
        ends of the compression window, a fixed pressure at intake BDC, or the exhaust back
        pressure over the exhaust stroke; "absolute" (an absolute sensor) and "none" (a trace
        pegged already): no offset; "auto" = "manifold" when the traces carry a manifold
        column, else "polytropic".
    polytropic_n : float or None
        Polytropic exponent of the compression fit and of the two-point method; None =
        fitted per cycle (the fit only).
    polytropic_window_deg : tuple of float
        Local angles (deg) of the compression fit: after IVC, before combustion; its ends
        are the two points of ``"two_point"``.
    intake_bdc_bar : float
        Absolute pressure at intake BDC of ``pegging_method = "fixed"``, bar.
    exhaust_bar : float or None
        Exhaust back pressure (absolute, bar) of ``pegging_method = "exhaust"``.
    exhaust_from_channel : bool
        Exhaust pegging on the recorded exhaust pressure (the traces' last column, ``p_exh``)
        instead of ``exhaust_bar``.
    exhaust_window_deg : tuple of float
        Local angles (deg) of the exhaust-stroke mean: after blow-down, before the overlap.
    peg_drift_bar : float
        Bound of the drift check: a cycle whose knot departs from the line through its
        neighbours' by more is flagged ``PEGGING_DRIFT`` (:func:`.pegging.knot_departure_bar`).
    geometry : EngineGeometry or None
        The engine (its volume curve, for the polytropic fit); None = the default engine.
    """

    firing_tdc_deg: tuple = FIRING_TDC_DEG
    peg_half_width_deg: float = 2.5
    min_contrast_bar: float = 1.0
    phase_deg: float | None = None
    phase_from: str = "pressure"
    cylinders: tuple | None = None
    pegging_method: str = "auto"
    polytropic_n: float | None = 1.32
    polytropic_window_deg: tuple = (-100.0, -30.0)
    intake_bdc_bar: float = 1.0
    geometry: EngineGeometry | None = None
    exhaust_bar: float | None = None
    exhaust_window_deg: tuple = (240.0, 300.0)
    exhaust_from_channel: bool = False
    peg_drift_bar: float = 0.1

    def __post_init__(self):
        n = len(self.firing_tdc_deg)
        if self.pegging_method not in PEGGING_METHODS:
            raise ValueError(f"pegging_method must be one of {PEGGING_METHODS}, got {self.pegging_method!r}")
        if self.cylinders is not None:
            bad = [c for c in self.cylinders if not (isinstance(c, int) and 1 <= c <= n)]
            if bad or not self.cylinders or len(set(self.cylinders)) != len(self.cylinders):
                raise ValueError(f"cylinders must be distinct cylinder numbers 1..{n} (the engine has {n}), "
                                 f"got {self.cylinders}")
        a, b = self.polytropic_window_deg
        if not -180.0 <= a < b < 0.0:
            raise ValueError(f"polytropic_window_deg must lie within compression, -180 <= a < b < 0 deg, "
                             f"got {self.polytropic_window_deg}")
        if self.polytropic_n is not None and not 1.0 < self.polytropic_n < 2.0:
            raise ValueError(f"polytropic_n must lie in (1, 2) (about 1.3 on compression), got {self.polytropic_n}")
        if not self.intake_bdc_bar > 0.0:
            raise ValueError(f"intake_bdc_bar must be > 0 bar (absolute), got {self.intake_bdc_bar}")
        if self.pegging_method == "two_point" and self.polytropic_n is None:
            raise ValueError("pegging_method 'two_point' needs a polytropic_n (the two points fix only the offset "
                             "and C); give one, e.g. 1.32, or use 'polytropic' with polytropic_n None to fit it")
        if self.pegging_method == "exhaust" and not self.exhaust_from_channel and not (
                self.exhaust_bar is not None and self.exhaust_bar > 0.0):
            raise ValueError(f"pegging_method 'exhaust' needs exhaust_bar > 0 (the exhaust back pressure, bar "
                             f"absolute: [pegging] exhaust_bar of the engine description), got {self.exhaust_bar}")
        a, b = self.exhaust_window_deg
        if not 180.0 <= a < b <= 360.0:
            raise ValueError(f"exhaust_window_deg must lie within the exhaust stroke, 180 <= a < b <= 360 deg, "
                             f"got {self.exhaust_window_deg}")
        if not self.peg_drift_bar > 0.0:
            raise ValueError(f"peg_drift_bar must be > 0 bar, got {self.peg_drift_bar}")

    @property
    def indicated(self) -> tuple:
        """Engine cylinders (1-based) of the pressure columns."""
        return tuple(self.cylinders) if self.cylinders is not None else tuple(range(1, len(self.firing_tdc_deg) + 1))


@dataclass(frozen=True)
class CylinderCycle:
    """Pegged (absolute) pressure of one cylinder over one cycle window.

    ``theta_local_deg`` / ``p_bar``: fine grid, -360..+360 deg inclusive. ``grid_*``:
    the low-passed grid over the same window. ``offset_bar``: the pegging offset at the
    knots of cycles k - 1, k and k + 1 (the intake BDCs -900, -180 and +540 deg for
    two-BDC pegging; :func:`.pegging.knot_local_deg`). ``t_start_s``, ``t_end_s``: the times of the
    window's first and last fine grid points (on the ADC's time axis; NaN: not known).
    """

    cycle: int
    cylinder: int
    firing_tdc_deg: float
    t_firing_tdc_s: float
    theta_local_deg: np.ndarray
    p_bar: np.ndarray
    grid_theta_local_deg: np.ndarray
    grid_p_bar: np.ndarray
    offset_bar: np.ndarray
    t_start_s: float = float("nan")
    t_end_s: float = float("nan")


@dataclass(frozen=True)
class EngineCycle:
    """Merged trace of engine cycle ``cycle`` on the grid (convention frame).

    ``theta_deg`` (n,) from ``720 k + tdc_1 - w/2`` for 720 deg (w = 720 / n_cylinders);
    ``p_bar`` (n,) the merged pressure, ``owner`` (n,) its cylinder (1-based),
    ``p_cyl_bar`` (n, n_cylinders) every cylinder's pegged pressure, ``t_s`` (n,).
    """

    cycle: int
    theta_deg: np.ndarray
    t_s: np.ndarray
    p_bar: np.ndarray
    owner: np.ndarray
    p_cyl_bar: np.ndarray


@dataclass(frozen=True)
class SkippedCycle:
    """A cycle that was not produced, and why. ``cylinder`` 0 = an engine cycle."""

    cycle: int
    cylinder: int
    reason: str


@dataclass(frozen=True)
class CyclesOut:
    """Output of one step. ``fine_runs``: (index into ``cylinder_cycles``, rows) of runs
    of consecutive cycles whose fine ``p_bar`` are the consecutive ``rows`` (n, n_fine) of
    one array, so that downstream kernels can take them in one call."""

    cylinder_cycles: tuple = ()
    engine_cycles: tuple = ()
    skipped: tuple = ()
    fine_runs: tuple = ()


@dataclass(frozen=True)
class GridBuffer:
    """Trigger-frame samples of one grid, NaN where nothing was delivered.

    Rows ``first .. end - 1`` are columns ``first - store_first ..`` of ``store``
    (channel-major: one contiguous row per channel, so that a cycle window of one
    channel is read from contiguous memory). ``store`` is
    append-only and may be shared with earlier states: ``written[0]`` (shared with them)
    counts its rows in use, and a state appends in place only when its own data end at
    that mark, i.e. no other state has appended there (otherwise it copies). A state's
    rows are therefore never changed after it was made: the stage stays pure, and
    appending costs O(new rows) instead of a copy of the whole buffer.
    """

    step_deg: float
    first: int = 0
    length: int = 0
    store_first: int = 0
    store: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    store_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    written: np.ndarray = field(default_factory=lambda: np.zeros(1, np.int64))

    @property
    def end(self) -> int:
        return self.first + self.length

    @property
    def values(self) -> np.ndarray:
        r = self.first - self.store_first
        return self.store[:, r:r + self.length].T

    @property
    def t_s(self) -> np.ndarray:
        r = self.first - self.store_first
        return self.store_t[r:r + self.length]


def put_trace(buf: GridBuffer, tr: AngleTrace) -> GridBuffer:
    vals, t = tr.values_bar, tr.t_s
    n = vals.shape[0]
    if buf.length == 0:
        first, gap = tr.first_index, 0
    else:
        first, gap = buf.first, tr.first_index - buf.end
        if gap < 0:
            raise ValueError(f"pressure grid index {tr.first_index} repeats (buffer ends at {buf.end})")
    add = gap + n
    row_end = buf.end - buf.store_first  # row of store after this state's data
    if (buf.length and buf.written[0] == row_end and row_end + add <= buf.store.shape[1]
            and buf.store.shape[0] == vals.shape[1]):
        store, store_t, written, store_first = buf.store, buf.store_t, buf.written, buf.store_first
    else:  # a new store holding the live rows, with room to grow
        live = buf.length if buf.length else 0
        cap = max(2 * (live + add), 4096)
        store = np.empty((vals.shape[1], cap))
        store_t = np.empty(cap)
        if live:
            r = buf.first - buf.store_first
            store[:, :live] = buf.store[:, r:r + live]
            store_t[:live] = buf.store_t[r:r + live]
        written, store_first, row_end = np.array([live], np.int64), first, live
    _put_rows(store, store_t, row_end, gap, vals, t)
    written[0] = row_end + add
    return GridBuffer(buf.step_deg, first, row_end + add - (first - store_first), store_first, store, store_t, written)


@numba.njit(cache=True, nogil=True)
def _put_rows(store, store_t, row, gap, vals, t):
    """``gap`` NaN columns at ``row``, then ``vals`` (n, n_ch) transposed and ``t`` (n,)."""
    for g in range(gap):
        store_t[row + g] = np.nan
        for c in range(store.shape[0]):
            store[c, row + g] = np.nan
    base = row + gap
    n = vals.shape[0]
    for c in range(store.shape[0]):
        dst = store[c, base:base + n]
        for i in range(np.uint64(n)):  # unsigned: no wraparound code, the loop vectorises
            dst[i] = vals[i, c]
    dst_t = store_t[base:base + n]
    for i in range(np.uint64(n)):
        dst_t[i] = t[i]


def adopt_fine_store(buf: GridBuffer, fs: FineStore, traces: Sequence[AngleTrace] = ()) -> GridBuffer | None:
    """``buf`` extended to the end of the pressure stage's fine store ``fs`` (a
    :class:`~crankpress.process.pressure.FineStore`) by referring to it, without copying;
    ``None`` when ``fs`` does not hold all of ``buf``'s rows or all of the step's new ``traces``
    (then the traces are copied).

    ``fs`` and ``buf`` come from the same stream, so equal indices hold equal values; the
    store has no holes inside ``[fs.first, fs.end)`` (it starts afresh at one, so a step whose
    data hold a hole, an excluded revolution, made traces before it in a store ``fs`` no longer
    holds: adopting ``fs`` would drop them, and every cycle before the hole with them)."""
    first = max(buf.first, fs.first)
    if buf.length and (buf.first < fs.first or buf.end > fs.end):
        return None
    if any(tr.first_index < fs.first for tr in traces):
        return None
    if fs.end < first:
        return None
    return GridBuffer(buf.step_deg, first, fs.end - first, fs.store_first, fs.store, fs.store_t, fs.written)


def trim_before(buf: GridBuffer, first: int) -> GridBuffer:
    k = min(max(first - buf.first, 0), buf.length)
    return evolve(buf, first=buf.first + k, length=buf.length - k)


@dataclass(frozen=True)
class CyclesState:
    """What the stage carries: buffers, phase, knot cache, next cycles to produce.

    ``n_cylinders`` counts the pressure columns (the indicated cylinders); column ``c`` is
    engine cylinder ``cylinders[c]`` (1-based) with its firing TDC at ``tdc_deg[c]``; the
    manifold, when recorded, is column ``n_cylinders``. ``pegging`` is the method in use
    ("auto" resolved at the first data)."""

    config: CyclesConfig
    n_cylinders: int
    fine: GridBuffer
    grid: GridBuffer
    phase_deg: float | None = None
    origin_deg: float = 0.0  # convention angle of the first fine sample
    end_deg: float | None = None  # convention angle of the record's end, once it has ended (cycles_flush)
    knots: dict = field(default_factory=dict)  # (cyl 0-based, k) -> offset bar or reason str
    next_k: tuple = ()  # per cylinder
    next_engine: int = 0
    cylinders: tuple = ()
    tdc_deg: tuple = ()
    pegging: str = "auto"


@numba.njit(cache=True, nogil=True)
def _column_mean(x, i0, i1):
    """Mean of ``x[i0:i1]``; NaN if any sample is NaN (plain loop sum / n)."""
    acc = 0.0
    for i in range(i0, i1):
        v = x[i]
        if v != v:
            return np.nan
        acc += v
    return acc / (i1 - i0)
