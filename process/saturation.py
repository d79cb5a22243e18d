"""ADC saturation and clipped columns: the share of a cylinder-cycle's raw samples that are
not the pressure but the end of the measuring range.

A saturated channel reads a constant where the pressure goes on rising: Pmax, IMEP and the
heat release of that cycle are wrong by an amount nobody can know. Two signatures, both
read from the raw samples of the cycle's window (-360..+360 deg), never from the resampled
trace (the cubic resampling overshoots at the corners of a flat top):

* **At the rail** (integer ADC codes): a code equal to the lowest or the highest code the
  converter can deliver (``-2**(bits-1)`` and ``2**(bits-1) - 1`` of a bipolar ADC of
  ``bits`` bits, from the recording's ``sensors.adc.bits``; the int16 limits when the bits
  are not stated). A converter delivers its end code for every input beyond it, so the
  sample is the rail and not the pressure.
* **Flat top** (any samples, also float columns of a text export or a scaled DAQ channel,
  whose range is not known): a run of at least :data:`FLAT_MIN_RUN` consecutive samples
  exactly equal to the cycle's highest sample, from which the trace falls on both sides by
  more than :data:`FLAT_DROP_QUANTA` quanta within one run length. A smooth peak that was
  only quantised cannot do that: near its maximum ``p = P - a t**2``, it stays at one code
  over a half-width ``h`` with ``a h**2 <= q`` (``q`` the quantum), so one run length
  (``2 h``) beyond the run, at ``3 h`` from the peak, it has fallen by at most ``9 q``, and
  its samples by at most ``10 q`` with the rounding; a trace clipped at ``c`` below a peak
  ``P`` falls there by ``8 (P - c)``, more than ``12 q`` once it is clipped by more than
  1.5 quanta. ``q`` is the smallest step between two consecutive samples of the window
  (one code for codes; a text column's last digit; for unquantised floats so small that
  any flat top counts). A run of two equal samples is an ordinary quantised peak.

  Noise can hold a smooth peak's top at one code for longer than the quantum alone, and at a
  few samples a degree (6000 rpm at 100 kS/s, 2000 rpm at 20 kS/s) its flanks then fall by more
  than 12 quanta within one run length. So a run must also stand below the peak its flanks
  describe: a parabola fitted by least squares to the :data:`FLAT_FIT_MIN` (at least; a quarter
  of the run's length) finite samples either side of the run is a smooth peak held at the top
  when it is concave and its value at the run's centre lies within :data:`FLAT_MARGIN_QUANTA`
  quanta plus :data:`FLAT_MARGIN_SD` standard errors of that value (from the fit's residual) of
  the run; a clipped trace's flanks point above it. A cut shallower than that margin is not
  found (a Pmax low by at most the margin).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numba
import numpy as np

from ..recording.blocks import AnalogBlock
from .coalesce import AnalogRun

__all__ = ["FLAT_MIN_RUN", "FLAT_DROP_QUANTA", "FLAT_FIT_MIN", "FLAT_MARGIN_QUANTA", "FLAT_MARGIN_SD",
           "SaturationState", "adc_rails", "saturated_fraction",
           "saturation_add", "cycle_saturation", "window_saturation"]

#: Fewest consecutive equal samples at the cycle's highest sample that can be a flat top.
FLAT_MIN_RUN = 3
#: Raw samples are held at most this long behind the newest, s: a cycle comes out of the chain a
#: coalesced run (4 s offline) and its own window (1.2 s at 100 rpm) after its first sample.
HOLD_S = 10.0
#: A flat top falls by more than this many quanta one run length beyond each of its ends;
#: a quantised smooth peak by at most 10 (module docstring).
FLAT_DROP_QUANTA = 12.0
#: Fewest samples either side of a run that its parabola is fitted to (a quarter of the run when more).
FLAT_FIT_MIN = 4
#: A run is a smooth peak held at the top when the parabola through its flanks comes within this
#: many quanta plus :data:`FLAT_MARGIN_SD` standard errors of it at the run's centre.
FLAT_MARGIN_QUANTA = 1.5
FLAT_MARGIN_SD = 3.0


def adc_rails(metadata: dict, dtype: np.dtype | None = None) -> tuple[int, int] | None:
    """The lowest and highest code of the recording's ADC: from ``sensors.adc.bits`` (a bipolar
    converter), else the limits of int16 codes; None for float samples (their range is not
    known: only a flat top shows them clipped)."""
    if dtype is not None and not np.issubdtype(dtype, np.integer):
        return None
    adc = (metadata.get("sensors") or {}).get("adc") or {}
    bits = adc.get("bits") if isinstance(adc, dict) else None
    if isinstance(bits, int) and not isinstance(bits, bool) and 2 <= bits <= 16:
        return -(1 << (bits - 1)), (1 << (bits - 1)) - 1
    return -(1 << 15), (1 << 15) - 1


def saturated_fraction(samples: np.ndarray, rails: tuple[int, int] | None) -> float:
    """Share of ``samples`` (one channel over one cycle, raw codes or float samples) at the ADC
    rail or on a flat top (module docstring); NaN for an empty window."""
    x = np.asarray(samples)
    out = np.empty(1)
    _fractions(x, np.zeros(1, np.int64), np.full(1, x.shape[0], np.int64), rails, out)
    return float(out[0])


def _fractions(x: np.ndarray, i0: np.ndarray, i1: np.ndarray, rails: tuple[int, int] | None, out: np.ndarray) -> None:
    """The saturated share of every window ``x[i0[w]:i1[w]]`` into ``out`` (NaN for an empty one): integer
    codes by :func:`_code_fractions` (with ``rails``), any other samples as float64 by :func:`_float_fractions`."""
    if np.issubdtype(x.dtype, np.integer):
        lo, hi = rails if rails is not None else (0, 0)
        _code_fractions(np.ascontiguousarray(x), i0, i1, rails is not None, int(lo), int(hi), out)
    else:
        _float_fractions(np.ascontiguousarray(x, dtype=np.float64), i0, i1, out)


@numba.njit(cache=True, nogil=True)
def _code_fractions(x, i0, i1, use_rails, lo, hi, out):
    """:func:`_fractions` of integer codes: the codes at or beyond the rails ``lo``/``hi`` (when
    ``use_rails``) and the flat tops. Loops over whole codes (every sample is finite) that vectorise;
    only a window with three samples at its top is searched for runs."""
    for w in range(i0.shape[0]):
        xw = x[i0[w]:max(i1[w], i0[w])]
        n = xw.shape[0]
        if n == 0:
            out[w] = np.nan
            continue
        n_bad = 0
        if use_rails:
            for i in range(n):
                n_bad += (xw[i] <= lo) | (xw[i] >= hi)
        top = xw[0]
        for i in range(n):
            top = max(top, xw[i])
        if n > FLAT_MIN_RUN and not (use_rails and (top <= lo or top >= hi)):  # at the rail: counted already
            n_top = 0
            for i in range(n):
                n_top += xw[i] == top
            if n_top >= FLAT_MIN_RUN:
                n_bad += _flat_top_samples(xw, top, True)
        out[w] = n_bad / n


@numba.njit(cache=True, nogil=True)
def _float_fractions(x, i0, i1, out):
    """:func:`_fractions` of float samples (no rails: only the flat tops; NaN and inf are not samples
    of the top). One pass finds the top and how often it occurs."""
    for w in range(i0.shape[0]):
        xw = x[i0[w]:max(i1[w], i0[w])]
        n = xw.shape[0]
        if n == 0:
            out[w] = np.nan
            continue
        n_finite = 0
        n_top = 0
        top = -np.inf
        for i in range(n):
            v = xw[i]
            if np.isfinite(v):
                n_finite += 1
                if v >= top:
                    n_top = n_top + 1 if v == top else 1
                    top = v
        n_bad = 0
        if n_finite > FLAT_MIN_RUN and n_top >= FLAT_MIN_RUN:
            n_bad = _flat_top_samples(xw, top, False)
        out[w] = n_bad / n


@numba.njit(cache=True, nogil=True)
def _flat_top_samples(x, top, codes):
    """How many samples of the window ``x`` lie on flat tops at ``top`` (its highest finite sample): runs
    of at least :data:`FLAT_MIN_RUN`, not the whole window, from which the trace falls on both sides
    (those inside the window and finite) by more than :data:`FLAT_DROP_QUANTA` quanta one run length
    beyond its ends. ``codes``: whole codes (the quantum is found at 1)."""
    n = x.shape[0]
    n_bad = 0
    q = -1.0  # found when a run needs it
    i, end = _first_at(x, top), _last_at(x, top) + 1  # the runs lie between
    while i < end:
        if x[i] != top:
            i += 1
            continue
        b = i
        while b < end and x[b] == top:
            b += 1
        run = b - i
        if run >= FLAT_MIN_RUN and run != n:
            n_drops = 0
            drop = np.inf
            for j in (i - run, b - 1 + run):
                if 0 <= j < n and np.isfinite(x[j]):
                    n_drops += 1
                    drop = min(drop, float(top) - float(x[j]))
            if n_drops and q < 0.0:
                q = _quantum(x, codes)
            if n_drops and drop > FLAT_DROP_QUANTA * q and not _held_peak(x, i, b, top, q):
                n_bad += run
        i = b
    return n_bad


@numba.njit(cache=True, nogil=True)
def _held_peak(x, i, b, top, q):
    """The run ``x[i:b]`` at ``top`` is a smooth peak held there by the quantum and the noise: the
    parabola fitted to the finite samples either side (:data:`FLAT_FIT_MIN`, or a quarter of the run)
    is concave and, at the run's centre, within ``FLAT_MARGIN_QUANTA q + FLAT_MARGIN_SD`` standard
    errors of ``top`` (module docstring). False when too few samples or a singular fit say nothing."""
    n = x.shape[0]
    run = b - i
    m = max(FLAT_FIT_MIN, run // 4)
    centre = 0.5 * (i + b - 1)
    half = 0.5 * run + m
    us, ys = np.empty(2 * m), np.empty(2 * m)  # the flanks: (sample - centre) / half, value - top
    k = 0
    for j in range(max(i - m, 0), min(b + m, n)):
        v = float(x[j])
        if (j < i or j >= b) and np.isfinite(v):
            us[k], ys[k] = (j - centre) / half, v - float(top)
            k += 1
    s0 = s1 = s2 = s3 = s4 = t0 = t1 = t2 = 0.0
    for f in range(k):
        u, y = us[f], ys[f]
        uu = u * u
        s0 += 1.0
        s1 += u
        s2 += uu
        s3 += uu * u
        s4 += uu * uu
        t0 += y
        t1 += y * u
        t2 += y * uu
    if s0 < 4.0:
        return False
    # the normal equations [[s0 s1 s2] [s1 s2 s3] [s2 s3 s4]] beta = [t0 t1 t2], by cofactors
    c00 = s2 * s4 - s3 * s3
    c01 = s2 * s3 - s1 * s4
    c02 = s1 * s3 - s2 * s2
    det = s0 * c00 + s1 * c01 + s2 * c02
    if not det > 1e-12 * s0 * s2 * s4:
        return False
    c11 = s0 * s4 - s2 * s2
    c12 = s1 * s2 - s0 * s3
    c22 = s0 * s2 - s1 * s1
    b0 = (c00 * t0 + c01 * t1 + c02 * t2) / det
    b1 = (c01 * t0 + c11 * t1 + c12 * t2) / det
    b2 = (c02 * t0 + c12 * t1 + c22 * t2) / det
    if not b2 < 0.0:
        return False
    ssr = 0.0
    for f in range(k):
        u = us[f]
        r = ys[f] - (b0 + b1 * u + b2 * u * u)
        ssr += r * r
    sd = np.sqrt(ssr / (s0 - 3.0) * c00 / det)
    return abs(b0) <= FLAT_MARGIN_QUANTA * q + FLAT_MARGIN_SD * sd


@numba.njit(cache=True, nogil=True)
def _first_at(x, value):
    """Index of the first sample of ``x`` equal to ``value`` (its length if none), 32 at a time."""
    n = x.shape[0]
    i = 0
    while i + 32 <= n:
        hit = False
        for k in range(32):
            hit |= x[i + k] == value
        if hit:
            break
        i += 32
    while i < n and x[i] != value:
        i += 1
    return i


@numba.njit(cache=True, nogil=True)
def _last_at(x, value):
    """Index of the last sample of ``x`` equal to ``value`` (-1 if none), 32 at a time."""
    i = x.shape[0]
    while i >= 32:
        hit = False
        for k in range(32):
            hit |= x[i - 32 + k] == value
        if hit:
            break
        i -= 32
    i -= 1
    while i >= 0 and x[i] != value:
        i -= 1
    return i


@numba.njit(cache=True, nogil=True)
def _quantum(x, codes):
    """The smallest finite step above 0 between consecutive samples of ``x``, 0 without one
    (``codes``: whole codes, none is smaller than 1)."""
    q = np.inf
    for i in range(x.shape[0] - 1):
        d = abs(float(x[i + 1]) - float(x[i]))
        if np.isfinite(d) and d > 0.0 and d < q:
            q = d
            if codes and q == 1.0:
                break
    return q if q < np.inf else 0.0


@dataclass(frozen=True)
class SaturationState:
    """The raw analogue blocks the cycles still to come may need, and the ADC's rails."""

    rails: tuple[int, int] | None = None
    blocks: tuple = ()  # AnalogBlock, oldest first

    def add(self, block: AnalogBlock | AnalogRun) -> SaturationState:
        """With ``block`` (an :class:`~.coalesce.AnalogRun` adds its blocks), without those more than
        :data:`HOLD_S` older than its end (when no cycle comes out to prune them: memory stays bounded)."""
        new = tuple(block.blocks) if isinstance(block, AnalogRun) else (block,)
        end = new[-1].first_sample + len(new[-1])
        return SaturationState(self.rails, self.blocks + new).prune(end - int(HOLD_S * block.sample_rate_hz))

    def prune(self, first_sample: int) -> SaturationState:
        """Without the blocks that end before ``first_sample``."""
        keep = tuple(b for b in self.blocks if b.first_sample + len(b) > first_sample)
        return self if len(keep) == len(self.blocks) else SaturationState(self.rails, keep)

    def samples(self, channel: str, i0: int, i1: int) -> np.ndarray:
        """Raw samples ``i0 .. i1 - 1`` of ``channel`` (those that are held)."""
        parts = []
        for b in self.blocks:
            s0, s1 = max(i0, b.first_sample), min(i1, b.first_sample + len(b))
            if s1 > s0:
                parts.append(b.codes[s0 - b.first_sample:s1 - b.first_sample, b.channel_index(channel)])
        return np.concatenate(parts) if parts else np.empty(0)

    def _held(self, channels: Sequence[str], i0: int, i1: int, w0: np.ndarray,
              w1: np.ndarray) -> tuple[dict, np.ndarray, np.ndarray] | None:
        """The held samples ``i0 .. i1 - 1`` of each of ``channels`` (by name) and where the held samples
        of each window ``w0[k] .. w1[k] - 1`` start and end in them: the samples of :meth:`samples`, when
        the blocks are in order, do not overlap and share a dtype (else None)."""
        spans = [(max(i0, b.first_sample), min(i1, b.first_sample + len(b)), b) for b in self.blocks]
        spans = [(s0, s1, b) for s0, s1, b in spans if s1 > s0]
        if not spans:
            empty = np.zeros(w0.shape[0], np.int64)
            return {ch: np.empty(0) for ch in channels}, empty, empty
        if any(a[1] > b[0] for a, b in zip(spans, spans[1:])) or len({b.codes.dtype for _, _, b in spans}) > 1:
            return None
        n = sum(s1 - s0 for s0, s1, _ in spans)
        xs = {ch: np.empty(n, spans[0][2].codes.dtype) for ch in channels}
        starts, lens = np.empty(len(spans), np.int64), np.empty(len(spans), np.int64)
        k = 0
        for j, (s0, s1, b) in enumerate(spans):
            rows = b.codes[s0 - b.first_sample:s1 - b.first_sample]
            for ch, x in xs.items():
                x[k:k + s1 - s0] = rows[:, b.channel_index(ch)]
            starts[j], lens[j], k = s0, s1 - s0, k + s1 - s0
        p0 = np.clip(w0[:, None] - starts[None, :], 0, lens[None, :]).sum(axis=1)  # held samples before w0
        p1 = np.clip(w1[:, None] - starts[None, :], 0, lens[None, :]).sum(axis=1)
        return xs, p0, p1


def saturation_add(state: SaturationState | None, block: AnalogBlock | AnalogRun,
                   rails: tuple[int, int] | None = None) -> SaturationState:
    """``state`` with ``block`` (a fresh state with the ADC's ``rails`` when None; no rails for float
    samples)."""
    if state is None:
        dtype = (block.codes if isinstance(block, AnalogBlock) else block.blocks[0].codes).dtype
        state = SaturationState(rails if np.issubdtype(dtype, np.integer) else None)
    return state.add(block)


def cycle_saturation(state: SaturationState | None, channel: str, t_start_s: float, t_end_s: float,
                     sample_rate_hz: float) -> float:
    """Saturated share of ``channel``'s samples between two times (a cycle's window), 0 when
    nothing is held or the times are not known."""
    return float(window_saturation(state, channel, np.array([t_start_s]), np.array([t_end_s]), sample_rate_hz)[0])


def window_saturation(state: SaturationState | None, channel: str | Sequence[str], t_start_s: np.ndarray,
                      t_end_s: np.ndarray, sample_rate_hz: float) -> np.ndarray:
    """:func:`cycle_saturation` of many windows at once (one pass over the held blocks, one kernel call
    per channel): the saturated share of ``channel``'s samples (or of ``channel[w]``'s, one name per
    window) from ``t_start_s[w]`` to ``t_end_s[w]`` (s), 0 where nothing is held or the times are not known."""
    t0, t1 = np.asarray(t_start_s, dtype=np.float64), np.asarray(t_end_s, dtype=np.float64)
    out = np.zeros(t0.shape[0])
    known = np.isfinite(t0) & np.isfinite(t1)
    if state is None or not sample_rate_hz > 0 or not known.any():
        return out
    w = np.flatnonzero(known)
    names = [channel] * t0.shape[0] if isinstance(channel, str) else list(channel)
    i0 = np.ceil(t0[w] * sample_rate_hz).astype(np.int64)
    i1 = np.floor(t1[w] * sample_rate_hz).astype(np.int64) + 1
    held = state._held(sorted({names[k] for k in w}), int(i0.min()), int(i1.max()), i0, i1)
    if held is None:  # blocks out of order: each window's samples on their own
        frac = np.array([saturated_fraction(state.samples(names[k], int(a), int(b)), state.rails)
                         for k, a, b in zip(w, i0, i1)])
    else:
        xs, p0, p1 = held
        frac = np.empty(w.shape[0])
        for ch, x in xs.items():
            mine = np.flatnonzero(np.array([names[k] == ch for k in w]))
            part = np.empty(mine.shape[0])
            _fractions(x, p0[mine], p1[mine], state.rails, part)
            frac[mine] = part
    out[w] = np.where(np.isnan(frac), 0.0, frac)
    return out
