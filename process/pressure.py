"""ADC samples -> uniform crank-angle grids (trigger frame), docs/method.md section 4.

Both the ADC and the encoder counters start at the same trigger (the first 1-ppr edge),
so ADC sample ``n`` is at ``t = n / fs`` on the counters' time axis. Every fine-track
edge of a valid revolution is a node ``(theta = 360 r + mark_deg[k], t)`` of the
crank angle <-> time map (``mark_deg`` from the encoder calibration). For each grid
angle ``theta_j = j * step`` the stage finds its time ``t_j`` by the local cubic
:func:`~crankpress.process.interp.lagrange4` through the nodes (the same map and the
same grid times as :mod:`crankpress.process.kinematics`, so pressure and kinematics
share their grid points), then the value of each channel at ``t_j`` by the 4-point
Lagrange cubic through the uniformly spaced ADC samples around it.

Two grids are produced:

* the **fine** grid (default 0.1 deg), unfiltered: the full bandwidth of the ADC, used
  for Pmax, its angle, IMEP and heat release. At 100 kS/s and 1000 rpm the ADC takes a
  sample every 0.06 deg, so the fine grid keeps the signal content (only white noise
  above 5 cycles/deg folds, its variance is unchanged).
* the **grid** (default 1 deg), the cylinder channels of the fine grid (the manifold is
  only needed at the intake BDCs, for pegging, on the fine grid) low-passed by a
  zero-phase windowed-sinc FIR (Kaiser, cut-off ``grid_cutoff`` of the grid's Nyquist,
  0.8 by default = 0.4 cycles/deg = 2.4 kHz at 1000 rpm, 4.8 kHz at 2000 rpm) and
  decimated. The cut-off is an order (angle-domain) cut-off, well above the ~1 kHz
  below which docs/method.md warns that Pmax and its location visibly change; the measured
  effect is in docs/processing-pressure.md.

The fine grid is written into an append-only channel-major store (:class:`FineStore`,
``PressureOut.fine_store``) that the cycle stage refers to instead of copying.

Angles are in the *trigger frame* (0 = the trigger TDC); :mod:`.cycles` finds the
firing TDC and moves to the convention frame. A flagged revolution breaks the node map:
grid points whose stencil would need it are never produced (the output jumps in index),
and downstream stages skip the cycles that touch the hole. The node runs before a break
are kept until all their grid points are made, so a block that holds a break (e.g. a
coalesced offline run) loses nothing before it.

Stage contract: ``pressure_step(state, item) -> (state, PressureOut)`` with ``item`` an
:class:`~crankpress.recording.blocks.AnalogBlock` (or a :class:`~.coalesce.AnalogRun` of
them) or a :class:`~crankpress.process.revolutions.Revolutions`, in any interleaving; pure. Each
output value depends only on the samples and nodes of its own stencil, computed by the
same arithmetic, so the output does not depend on how the input was split (bit-exact).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import numba
import numpy as np

from ..recording.blocks import AnalogBlock
from .calibration import EncoderCalibration
from .coalesce import AnalogRun
from .design_cache import design_array
from .interp import _lagrange4_grid
from .revolutions import Revolutions
from .simd import cubic_row4
from .state import evolve

__all__ = ["PressureConfig", "AngleTrace", "FineStore", "PressureOut", "PressureState", "pressure_init",
           "pressure_step", "grid_fir", "PressureInputError"]


class PressureInputError(ValueError):
    """An analogue block does not fit the stream (wrong channels, gap, rate change)."""


@dataclass(frozen=True)
class PressureConfig:
    """Settings of the angle resampling.

    Parameters
    ----------
    cylinder_channels : tuple of str
        Piezo channels, cylinder 1 first (relative bar).
    manifold_channel : str or None
        Absolute manifold pressure channel (bar); None = not recorded (the cycle stage then
        pegs without it, :mod:`.pegging`).
    fine_step_deg : float
        Step of the unfiltered fine grid, deg; must divide ``grid_step_deg`` and 180.
    grid_step_deg : float
        Step of the low-passed output grid, deg.
    grid_cutoff : float
        FIR cut-off as a fraction of the grid's Nyquist frequency (0 < f <= 1).
    fir_half_width : int
        FIR half-length in grid steps (taps = 2 * half_width * ratio + 1).
    kaiser_beta : float
        Kaiser window parameter of the FIR.
    fine_keep_deg : float
        How much of the fine grid a new fine store starts with (the store rolls over when
        full), deg: enough for the cycle stage's window and knots, so it can use the store
        without copying.
    """

    cylinder_channels: tuple = ("p_cyl1", "p_cyl2", "p_cyl3")
    manifold_channel: str | None = "p_man"
    fine_step_deg: float = 0.1
    grid_step_deg: float = 1.0
    grid_cutoff: float = 0.8
    fir_half_width: int = 4
    kaiser_beta: float = 6.0
    fine_keep_deg: float = 3600.0

    def __post_init__(self):
        r = self.grid_step_deg / self.fine_step_deg
        if self.fine_step_deg <= 0 or abs(r - round(r)) > 1e-9 or round(r) < 1:
            raise ValueError(f"grid_step_deg {self.grid_step_deg} must be a whole multiple of "
                             f"fine_step_deg {self.fine_step_deg}")
        q = 180.0 / self.fine_step_deg
        if abs(q - round(q)) > 1e-9:
            raise ValueError(f"fine_step_deg {self.fine_step_deg} must divide 180 deg")
        if not 0.0 < self.grid_cutoff <= 1.0:
            raise ValueError(f"grid_cutoff must lie in (0, 1], got {self.grid_cutoff}")
        if not self.cylinder_channels:
            raise ValueError("cylinder_channels is empty: at least one cylinder pressure channel (p_cyl<N>) is needed")

    @property
    def ratio(self) -> int:
        """Fine samples per grid step."""
        return int(round(self.grid_step_deg / self.fine_step_deg))

    @property
    def channels(self) -> tuple:
        """All channels in output column order: cylinders, then the manifold (if any)."""
        return tuple(self.cylinder_channels) + ((self.manifold_channel,) if self.manifold_channel else ())


def grid_fir(cfg: PressureConfig) -> np.ndarray:
    """Taps of the anti-alias FIR on the fine grid (odd length, unit DC gain)."""
    return _grid_fir(cfg.ratio, cfg.fir_half_width, cfg.grid_cutoff, cfg.kaiser_beta).copy()


@functools.lru_cache(maxsize=32)
def _grid_fir(ratio: int, half_width: int, grid_cutoff: float, kaiser_beta: float) -> np.ndarray:
    n = 2 * half_width * ratio + 1
    if ratio == 1:
        h = np.zeros(n)
        h[n // 2] = 1.0
        return h
    cutoff = grid_cutoff / ratio  # fraction of the fine grid's Nyquist
    h = design_array("grid_fir", {"taps": n, "cutoff": cutoff, "kaiser_beta": kaiser_beta},
                     lambda: _kaiser_firwin(n, cutoff, kaiser_beta))
    return h / h.sum()


def _kaiser_firwin(n: int, cutoff: float, kaiser_beta: float) -> np.ndarray:
    import scipy.signal  # only on a design cache miss (.design_cache)

    return np.asarray(scipy.signal.firwin(n, cutoff, window=("kaiser", kaiser_beta)), dtype=np.float64)


@dataclass(frozen=True)
class AngleTrace:
    """A contiguous stretch of a uniform crank-angle grid (trigger frame).

    Row ``i`` is at ``(first_index + i) * step_deg`` deg from the trigger TDC, passed
    at ``t_s[i]`` s. ``values_bar`` columns follow ``channels`` (piezo relative bar,
    manifold absolute bar).
    """

    first_index: int
    step_deg: float
    t_s: np.ndarray  # (n,)
    values_bar: np.ndarray  # (n, n_channels)
    channels: tuple

    def __len__(self) -> int:
        return int(self.t_s.shape[0])

    @property
    def theta_deg(self) -> np.ndarray:
        return (self.first_index + np.arange(len(self))) * self.step_deg


@dataclass(frozen=True)
class FineStore:
    """The fine grid points the stage retains: fine indices ``first .. end - 1`` are
    columns ``first - store_first ..`` of ``store`` (n_ch, cap), channel-major, and of
    ``store_t``. Append-only: columns before ``written[0]`` never change, so a later stage
    may keep referring to them instead of copying (``written`` is shared by every state
    that appends to ``store``; a state appends in place only at that mark)."""

    store: np.ndarray
    store_t: np.ndarray
    written: np.ndarray
    store_first: int
    first: int
    end: int


@dataclass(frozen=True)
class PressureOut:
    """Output of one step: new stretches of the fine and of the (filtered) grid, and the
    fine store they live in (``None`` when no fine point was made)."""

    fine: tuple = ()
    grid: tuple = ()
    fine_store: FineStore | None = None


def _empty(shape=(0,)):
    return np.zeros(shape)


@dataclass(frozen=True)
class PressureState:
    """What the stage carries between inputs (see :func:`pressure_init`)."""

    config: PressureConfig
    mark_deg: np.ndarray
    fir: np.ndarray
    timebase_hz: float = 80.0e6
    sample_rate_hz: float = 0.0
    col: tuple = ()  # column of each output channel in the analogue blocks
    samples_first: int = 0  # ADC sample index of samples[0]
    adc_first: int = 0  # ADC sample index of the stream's first sample
    samples: np.ndarray = field(default_factory=lambda: _empty((0, 0)))  # raw codes or float samples (output columns)
    code_scale: np.ndarray = field(default_factory=_empty)  # value = code * scale + offset, per column
    code_offset: np.ndarray = field(default_factory=_empty)
    scaling: tuple = ()  # the channels' (volts_per_code, volts_offset, unit_per_volt, unit_offset)
    next_sample: int = 0  # expected first_sample of the next analogue block
    node_theta: np.ndarray = field(default_factory=_empty)
    node_t: np.ndarray = field(default_factory=_empty)
    pending: tuple = ()  # earlier node runs, ended by a break, whose grid points are not all made yet
    last_rev: int = -2
    next_fine: int = -(2**62)  # next fine grid index to compute (= end of the stored stretch; none yet)
    fine_store: np.ndarray = field(default_factory=lambda: _empty((0, 0)))  # (n_ch, cap) channel-major
    fine_store_t: np.ndarray = field(default_factory=_empty)
    fine_written: np.ndarray = field(default_factory=lambda: np.zeros(1, np.int64))  # columns in use (shared)
    fine_store_first: int = 0  # fine grid index of column 0
    fine_first: int = 0  # first fine grid index retained
    fir_first: int = 0  # first fine grid index of the hole-free stretch (FIR input)
    next_grid: int = -(2**62)  # none yet: the first follows the fine grid (marks before the first index too)


def pressure_init(calibration: EncoderCalibration | None = None,
                  config: PressureConfig | None = None,
                  timebase_hz: float = 80.0e6) -> PressureState:
    """Initial state; ``calibration`` gives the true mark angles (nominal if ``None``)."""
    cal = calibration if calibration is not None else EncoderCalibration.nominal()
    cfg = config if config is not None else PressureConfig()
    return PressureState(config=cfg, mark_deg=np.asarray(cal.mark_deg, dtype=np.float64),
                         fir=grid_fir(cfg), timebase_hz=float(timebase_hz))


_SIXTH = 1.0 / 6.0


@numba.njit(cache=True, nogil=True)
def _interp_samples(samples, first, u, out):
    """4-point Lagrange cubic through uniformly spaced samples.

    ``samples`` (n, n_ch) starts at sample index ``first``; ``u`` (m,) are fractional
    sample indices with ``first + 1 <= floor(u) <= first + n - 3``; ``out`` (m, n_ch).
    """
    for j in range(u.shape[0]):
        i0 = int(math.floor(u[j]))
        s = u[j] - i0
        w0 = -s * (s - 1.0) * (s - 2.0) * _SIXTH
        w1 = (s + 1.0) * (s - 1.0) * (s - 2.0) * 0.5
        w2 = -(s + 1.0) * s * (s - 2.0) * 0.5
        w3 = (s + 1.0) * s * (s - 1.0) * _SIXTH
        k = i0 - first
        for c in range(samples.shape[1]):
            out[j, c] = (w0 * samples[k - 1, c] + w1 * samples[k, c]
                         + w2 * samples[k + 1, c] + w3 * samples[k + 2, c])


#: Points per block of :func:`_interp_codes4` (its weights and indices stay in L1).
_INTERP_BLOCK = 1024


@numba.njit(cache=True, nogil=True)
def _interp_codes4(codes, first, t, fs, scale, offset, out, col0):
    """:func:`_interp_samples` (4 channels) at the fractional sample indices ``u = t * fs``
    through raw codes, then ``* scale + offset`` per channel, into columns ``col0 ..`` of the
    channel-major ``out`` (4, cap) (the same values as :func:`_interp_samples` followed by
    the scaling, bit-identical to :func:`_interp_codes`).

    Per block of points, first the sample indices and the weights (a loop LLVM vectorises),
    then the four channels of each point at once in vector arithmetic (:func:`.simd.cubic_row4`).
    """
    if codes.shape[0] >= 2**31:
        raise ValueError("more than 2**31 ADC samples held at once")
    sc = (scale[0], scale[1], scale[2], scale[3])
    of = (offset[0], offset[1], offset[2], offset[3])
    o0, o1, o2, o3 = out[0], out[1], out[2], out[3]
    nb_max = _INTERP_BLOCK
    k_rel = np.empty(nb_max, np.int32)
    w0, w1, w2, w3 = np.empty(nb_max), np.empty(nb_max), np.empty(nb_max), np.empty(nb_max)
    m = t.shape[0]
    for b in range(0, m, nb_max):
        nb = min(nb_max, m - b)
        tb = t[b:b + nb]
        for j in range(nb):
            u = tb[j] * fs
            f = math.floor(u)
            s = u - f
            k_rel[j] = np.int32(f - first)  # >= 1 (the caller's contract)
            w0[j] = -s * (s - 1.0) * (s - 2.0) * _SIXTH
            w1[j] = (s + 1.0) * (s - 1.0) * (s - 2.0) * 0.5
            w2[j] = -(s + 1.0) * s * (s - 2.0) * 0.5
            w3[j] = (s + 1.0) * s * (s - 1.0) * _SIXTH
        for j in range(nb):
            v0, v1, v2, v3 = cubic_row4(codes, np.uint64(k_rel[j]), w0[j], w1[j], w2[j], w3[j], sc, of)
            r = np.uint64(col0 + b + j)
            o0[r] = v0
            o1[r] = v1
            o2[r] = v2
            o3[r] = v3


@numba.njit(cache=True, nogil=True)
def _interp_codes(codes, first, t, fs, scale, offset, out, col0):
    """:func:`_interp_codes4` for any number of channels (the same arithmetic)."""
    for j in range(t.shape[0]):
        u = t[j] * fs
        i0 = int(math.floor(u))
        s = u - i0
        w0 = -s * (s - 1.0) * (s - 2.0) * _SIXTH
        w1 = (s + 1.0) * (s - 1.0) * (s - 2.0) * 0.5
        w2 = -(s + 1.0) * s * (s - 2.0) * 0.5
        w3 = (s + 1.0) * s * (s - 1.0) * _SIXTH
        k = i0 - first
        for c in range(codes.shape[1]):
            v = (w0 * codes[k - 1, c] + w1 * codes[k, c] + w2 * codes[k + 1, c] + w3 * codes[k + 2, c])
            out[c, col0 + j] = v * scale[c] + offset[c]


@numba.njit(cache=True, nogil=True)
def _fir_decimate(x, h, ratio, start, n_out, out):
    """``out[c, m] = sum_k h[k] x[c, start + m ratio + k]`` (channel-major: ``x`` (n_ch, n),
    ``out`` (n_ch, n_out)), summed in tap order."""
    nt = h.shape[0]
    for c in range(x.shape[0]):
        for m in range(n_out):
            base = start + m * ratio
            acc = 0.0
            for k in range(nt):
                acc += h[k] * x[c, base + k]
            out[c, m] = acc


@numba.njit(cache=True, nogil=True)
def _fir_decimate3(x, h, ratio, start, n_out, out):
    """:func:`_fir_decimate` of the first 3 rows of ``x`` (the same sums in the same order).

    Two outputs of the three channels at a time (six independent accumulator chains),
    with unsigned indices (no negative-index wraparound code in the inner loop).
    """
    nt = h.shape[0]
    x0, x1, x2 = x[0], x[1], x[2]
    d = np.uint64(ratio)
    m = 0
    while m < n_out:
        pair = m + 1 < n_out
        i0 = np.uint64(start + m * ratio)
        i1 = i0 + d if pair else i0  # (a lone last output: computed twice)
        a0 = a1 = a2 = 0.0
        c0 = c1 = c2 = 0.0
        for k in range(nt):
            hk = h[k]
            i = i0 + np.uint64(k)
            j = i1 + np.uint64(k)
            a0 += hk * x0[i]
            a1 += hk * x1[i]
            a2 += hk * x2[i]
            c0 += hk * x0[j]
            c1 += hk * x1[j]
            c2 += hk * x2[j]
        out[0, m] = a0
        out[1, m] = a1
        out[2, m] = a2
        if pair:
            out[0, m + 1] = c0
            out[1, m + 1] = c1
            out[2, m + 1] = c2
        m += 2


@numba.njit(cache=True, nogil=True)
def _fir_decimate4(x, h, ratio, start, n_out, out):
    """:func:`_fir_decimate` for exactly 4 channels (the same sums in the same order).

    Two outputs of all four channels at a time (eight independent accumulator chains),
    with unsigned indices (no negative-index wraparound code in the inner loop).
    """
    nt = h.shape[0]
    x0, x1, x2, x3 = x[0], x[1], x[2], x[3]
    d = np.uint64(ratio)
    m = 0
    while m < n_out:
        pair = m + 1 < n_out
        i0 = np.uint64(start + m * ratio)
        i1 = i0 + d if pair else i0  # (a lone last output: computed twice)
        a0 = a1 = a2 = a3 = 0.0
        c0 = c1 = c2 = c3 = 0.0
        for k in range(nt):
            hk = h[k]
            i = i0 + np.uint64(k)
            j = i1 + np.uint64(k)
            a0 += hk * x0[i]
            a1 += hk * x1[i]
            a2 += hk * x2[i]
            a3 += hk * x3[i]
            c0 += hk * x0[j]
            c1 += hk * x1[j]
            c2 += hk * x2[j]
            c3 += hk * x3[j]
        out[0, m] = a0
        out[1, m] = a1
        out[2, m] = a2
        out[3, m] = a3
        if pair:
            out[0, m + 1] = c0
            out[1, m + 1] = c1
            out[2, m + 1] = c2
            out[3, m + 1] = c3
        m += 2


def _channel_scaling(block: AnalogBlock | AnalogRun, col: tuple) -> tuple:
    return tuple((ch.volts_per_code, ch.volts_offset, ch.unit_per_volt, ch.unit_offset)
                 for ch in (block.channels[i] for i in col))


def _add_samples(state: PressureState, block: AnalogBlock | AnalogRun) -> PressureState:
    """Append the codes of an :class:`AnalogBlock` or of an :class:`~.coalesce.AnalogRun`
    (whose blocks share their channels and continue each other: checked on the first)."""
    cfg = state.config
    if not state.col:
        try:
            col = tuple(block.channel_index(name) for name in cfg.channels)
        except KeyError as exc:
            raise PressureInputError(f"analogue block at sample {block.first_sample}: {exc.args[0]}") from None
        scaling = _channel_scaling(block, col)
        scale = np.array([a * c for a, b, c, d in scaling])
        offset = np.array([b * c + d for a, b, c, d in scaling])
        dtype = (block.codes if isinstance(block, AnalogBlock) else block.parts[0]).dtype
        state = evolve(state, col=col, sample_rate_hz=float(block.sample_rate_hz),
                       samples=np.zeros((0, len(col)), dtype), samples_first=block.first_sample,
                       adc_first=block.first_sample, next_sample=block.first_sample, code_scale=scale,
                       code_offset=offset, scaling=scaling)
    if block.first_sample != state.next_sample:
        raise PressureInputError(
            f"analogue block starts at sample {block.first_sample}, expected {state.next_sample} "
            f"({block.first_sample - state.next_sample} samples lost or repeated)")
    if block.sample_rate_hz != state.sample_rate_hz:
        raise PressureInputError(f"analogue sample rate changed from {state.sample_rate_hz} to "
                                 f"{block.sample_rate_hz} Hz at sample {block.first_sample}")
    n = len(block)
    if not n:
        return state
    if _channel_scaling(block, state.col) != state.scaling:
        raise PressureInputError(f"analogue channel scaling changed at sample {block.first_sample}")
    parts = [block.codes] if isinstance(block, AnalogBlock) else block.parts
    if parts[0].dtype != state.samples.dtype:
        raise PressureInputError(f"analogue samples change from {state.samples.dtype} to {parts[0].dtype} "
                                 f"at sample {block.first_sample}; a stream keeps one dtype")
    if state.col != tuple(range(parts[0].shape[1])):
        parts = [c[:, list(state.col)] for c in parts]
    return evolve(state, samples=np.concatenate([state.samples, *parts]), next_sample=block.first_sample + n)


def _add_revolutions(state: PressureState, revs: Revolutions) -> PressureState:
    theta, t, last = state.node_theta, state.node_t, state.last_rev
    pending = list(state.pending)

    def close(theta, t):  # the map breaks: keep the run until its grid points are made
        if theta.shape[0] >= 4:
            pending.append((theta, t))
        return _empty(), _empty()

    for r, last_r, th_new, t_new in revs.runs(state.mark_deg, state.timebase_hz):
        if th_new is None:  # a flagged revolution
            theta, t = close(theta, t)
            last = -2
            continue
        assert t_new is not None  # None together with th_new
        if r != last + 1:
            close(theta, t)
            theta, t = th_new, t_new
        else:
            theta, t = np.concatenate((theta, th_new)), np.concatenate((t, t_new))
        last = last_r
    return evolve(state, node_theta=theta, node_t=t, last_rev=last, pending=tuple(pending))


@numba.njit(cache=True, nogil=True)
def _fine_kernel(th, tn, j0, j1, step, fs, samples, first, col0, t_out, vals_out, scale, offset):
    """Fine grid points ``j0 .. j1 - 1`` into columns ``col0 ..`` of ``t_out`` (cap,) and
    the channel-major ``vals_out`` (n_ch, cap).

    Time of each grid angle by :func:`_lagrange4_grid` through the nodes, then the samples
    by the 4-point Lagrange cubic through the raw codes, scaled ``* scale + offset`` per
    channel (the cubic reproduces a linear map), for as many leading points as the
    samples cover. Returns their number, or -1 when the first point needs samples before
    ``first``. Columns past the returned count may have been written (times only).
    """
    nq = j1 - j0
    t = t_out[col0:col0 + nq]
    _lagrange4_grid(th, tn, j0, step, t)
    n = samples.shape[0]
    m = 0
    for j in range(nq):
        f = math.floor(t[j] * fs)
        if f < first + 1:
            if j == 0:
                return -1
            break
        if f > first + n - 3:
            break
        m += 1
    if samples.shape[1] == 4:
        _interp_codes4(samples, first, t[:m], fs, scale, offset, vals_out, col0)
    else:
        _interp_codes(samples, first, t[:m], fs, scale, offset, vals_out, col0)
    return m


#: Least number of columns of a new fine store (a store rolls over only every few seconds of data).
_MIN_STORE_COLUMNS = 1 << 19


def _fine_room(state: PressureState, j0: int, j1: int, n_ch: int) -> PressureState:
    """State whose fine store can take points ``j0 .. j1 - 1`` in place.

    Appends after this state's own last point when it continues it and no other state
    has appended there (the ``fine_written`` mark); otherwise a new store, holding the
    last ``fine_keep_deg`` of the stretch when ``j0`` continues it (nothing at a hole).
    """
    cfg = state.config
    store, first, end = state.fine_store, state.fine_first, state.next_fine
    continues = store.shape[1] > 0 and end == j0 and store.shape[0] == n_ch
    if (continues and state.fine_written[0] == end - state.fine_store_first
            and j1 - state.fine_store_first <= store.shape[1]):
        return state
    keep_from = max(first, end - max(int(round(cfg.fine_keep_deg / cfg.fine_step_deg)), state.fir.shape[0])) \
        if continues else j0
    live = j0 - keep_from
    cap = max(2 * (j1 - keep_from), _MIN_STORE_COLUMNS)
    new, new_t = np.empty((n_ch, cap)), np.empty(cap)
    if live:
        r = keep_from - state.fine_store_first
        new[:, :live] = store[:, r:r + live]
        new_t[:live] = state.fine_store_t[r:r + live]
    return evolve(state, fine_store=new, fine_store_t=new_t, fine_written=np.array([live], np.int64),
                  fine_store_first=keep_from, fine_first=keep_from,
                  fir_first=state.fir_first if continues else j0)


def _produce_fine(state: PressureState, th: np.ndarray, tn: np.ndarray) -> tuple:
    """Compute every fine grid point of the node run ``th``/``tn`` whose node and sample
    stencils are complete, into the fine store (after the stretch it continues, or
    starting afresh at a hole).

    Returns (state, trace or None, whether the run has no points left to make, the number
    of leading nodes no longer needed).
    """
    cfg = state.config
    if th.shape[0] < 4:
        return state, None, True, 0
    if state.samples.shape[0] < 4 or state.sample_rate_hz <= 0:
        return state, None, False, 0
    step = cfg.fine_step_deg
    j0 = max(state.next_fine, int(math.ceil(th[1] / step - 1e-9)))
    while j0 * step < th[1]:
        j0 += 1
    j1 = int(math.ceil(th[-2] / step))  # exclusive: theta < th[-2]
    while j1 > j0 and (j1 - 1) * step >= th[-2]:
        j1 -= 1
    if j1 <= j0:
        return state, None, True, 0
    n_ch = state.samples.shape[1]
    room = _fine_room(state, j0, j1, n_ch)
    first = state.samples_first
    col0 = j0 - room.fine_store_first
    m = _fine_kernel(th, tn, j0, j1, step, state.sample_rate_hz, state.samples, first, col0, room.fine_store_t,
                     room.fine_store, state.code_scale, state.code_offset)
    if m < 0 and first == state.adc_first:  # edges latched before the ADC started: skip those grid points
        u = np.floor(room.fine_store_t[col0:col0 + j1 - j0] * state.sample_rate_hz)
        skip = int(np.argmax(u >= first + 1)) if np.any(u >= first + 1) else j1 - j0
        if skip == j1 - j0:
            return evolve(state, next_fine=j1), None, True, 0
        return _produce_fine(evolve(state, next_fine=j0 + skip), th, tn)
    if m < 0:  # the samples were trimmed away (cannot happen in order)
        raise PressureInputError(f"ADC samples before {first} are needed at {j0 * step:.1f} deg")
    if m == 0:
        return state, None, False, 0
    state = room
    state.fine_written[0] = col0 + m
    trace = AngleTrace(j0, step, state.fine_store_t[col0:col0 + m], state.fine_store[:, col0:col0 + m].T,
                       cfg.channels)
    # trim: nodes well behind, samples before the last stencil
    u_last = state.fine_store_t[col0 + m - 1] * state.sample_rate_hz
    keep_s = max(int(math.floor(u_last)) - 2 - first, 0)
    keep_n = max(int(np.searchsorted(th, (j0 + m - 1) * step - 3.0)) - 2, 0)
    state = evolve(state, next_fine=j0 + m, samples=state.samples[keep_s:], samples_first=first + keep_s)
    return state, trace, j0 + m == j1, keep_n


def _produce_grid(state: PressureState) -> tuple[PressureState, AngleTrace | None]:
    """The grid points whose FIR stencil now lies in the fine store's hole-free stretch."""
    cfg = state.config
    ratio, half = cfg.ratio, (state.fir.shape[0] - 1) // 2
    last = state.next_fine - 1
    m0 = max(state.next_grid, -(-(state.fir_first + half) // ratio))
    m1 = (last - half) // ratio  # inclusive
    if m1 < m0:
        return state, None
    n_out = m1 - m0 + 1
    n_cyl = len(cfg.cylinder_channels)  # the manifold is only used at the intake BDCs (fine grid)
    cyl = state.fine_store[:n_cyl]
    out = np.empty((n_cyl, n_out))
    kernel = _fir_decimate3 if n_cyl == 3 else _fir_decimate4 if n_cyl == 4 else _fir_decimate
    kernel(cyl, state.fir, ratio, m0 * ratio - half - state.fine_store_first, n_out, out)
    c0 = m0 * ratio - state.fine_store_first
    t = state.fine_store_t[c0:c0 + (n_out - 1) * ratio + 1:ratio].copy()
    return evolve(state, next_grid=m1 + 1), AngleTrace(m0, cfg.grid_step_deg, t, out.T, tuple(cfg.cylinder_channels))


def fine_store_view(state: PressureState) -> FineStore | None:
    """The fine points the stage retains, as a :class:`FineStore` (``None`` before any)."""
    if state.fine_store.shape[1] == 0:
        return None
    return FineStore(state.fine_store, state.fine_store_t, state.fine_written, state.fine_store_first,
                     state.fine_first, state.next_fine)


def pressure_step(state: PressureState,
                  item: AnalogBlock | AnalogRun | Revolutions) -> tuple[PressureState, PressureOut]:
    """Add an analogue block or revolutions; return the grid stretches now complete.

    Parameters
    ----------
    state : PressureState
        From :func:`pressure_init` or the previous step.
    item : AnalogBlock, AnalogRun or Revolutions
        ADC codes, int16 or float samples (converted with the channels' scalings; the
        kernels are compiled per dtype, so an int16 stream is computed exactly as before;
        an :class:`~.coalesce.AnalogRun` is the same as its blocks one by one) or indexed
        encoder edges.

    Returns
    -------
    state : PressureState
    out : PressureOut
        ``fine`` and ``grid`` tuples of :class:`AngleTrace` (trigger frame), possibly empty.
    """
    if isinstance(item, (AnalogBlock, AnalogRun)):
        state = _add_samples(state, item)
    elif isinstance(item, Revolutions):
        state = _add_revolutions(state, item)
    else:
        raise TypeError(f"pressure_step takes AnalogBlock, AnalogRun or Revolutions, not {type(item).__name__}")
    fines, grids = [], []

    def produce(state, th, tn):
        state, fine, done, keep_n = _produce_fine(state, th, tn)
        if fine is not None:
            fines.append(fine)
            state, grid = _produce_grid(state)
            if grid is not None:
                grids.append(grid)
        return state, done, keep_n

    # runs that ended at a break first (oldest first; a run is dropped once all its points
    # are made), then the current run: a block holding a break loses nothing before it
    pending = list(state.pending)
    while pending:
        th, tn = pending[0]
        state, done, keep_n = produce(state, th, tn)
        if not done:
            pending[0] = (th[keep_n:], tn[keep_n:])
            break
        pending.pop(0)
    state = evolve(state, pending=tuple(pending))
    if not pending:
        state, _done, keep_n = produce(state, state.node_theta, state.node_t)
        if keep_n:
            state = evolve(state, node_theta=state.node_theta[keep_n:], node_t=state.node_t[keep_n:])
    return state, PressureOut(tuple(fines), tuple(grids), fine_store_view(state) if fines else None)
