"""Edges of a time-sampled pulse or tooth signal, with hysteresis and sub-sample timing.

Many test beds sample the encoder's pulse trains or a tooth-wheel pickup (Hall or
inductive) as an ordinary analogue channel. :func:`extract_edges` finds its rising (or
falling) edges: an edge is armed once the signal has been at or below ``low`` and fires
when it reaches ``high``; its time is the last crossing of ``level`` (default midway)
before that, linearly interpolated between the two samples around it. Noise that wiggles
around ``level`` without reaching ``high`` cannot make extra edges.

:func:`find_gaps` marks the first tooth after each missing-tooth gap and
:func:`tooth_block` / :func:`counter_block` turn edge times into the same raw blocks the
counter and CAN paths produce (ticks of a stated timebase), so processing is unchanged.

:func:`extract_edges_auto` derives the thresholds from the signal's running range
instead (an inductive pickup's amplitude follows the speed), :func:`detect_wheel` finds
teeth and missing teeth from the edge periods and :func:`merge_split_teeth` joins the two
edges of a split tooth beside the gap. :func:`drop_glitches` removes the transitions of
pulses and dips too narrow to be a tooth (double edges) and counts them, and
:func:`gap_quality` counts the clean gaps of an edge, to choose the edge polarity.

The kernels carry their state between calls (``state`` in, state out), so a long
recording can be processed in chunks with the same result as in one piece.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np
from numpy.typing import ArrayLike

from ..recording.blocks import CounterBlock, CounterKind, Marker, ToothBlock
from ..wheel import Wheel, WheelError

__all__ = ["EdgeState", "AutoEdgeState", "extract_edges", "extract_edges_auto", "find_gaps", "tooth_block",
           "counter_block", "WheelGuess", "detect_wheel", "split_gaps", "merge_split_teeth", "drop_glitches",
           "transitions", "gap_quality", "PLAUSIBLE_MAX_RPM", "PLAUSIBLE_MAX_TEETH", "GLITCH_FRACTION", "GLITCH_US",
           "close_edges", "double_edge_markers", "WheelDoubt"]

#: The highest crank speed a recorded engine is taken to reach, rpm, and the most teeth a crank
#: wheel has: together the shortest plausible tooth period, 60 / (20000 * 60) s = 50 us.
PLAUSIBLE_MAX_RPM = 20_000.0
PLAUSIBLE_MAX_TEETH = 60
#: A level held for less than this fraction of the shortest plausible tooth period is a glitch
#: (a tooth's pulse and the space after it each last about half a period).
GLITCH_FRACTION = 0.2
#: The default glitch width of tooth and cam signals, us: 0.2 x 50 us = 10 us.
GLITCH_US = GLITCH_FRACTION * 60.0 / (PLAUSIBLE_MAX_RPM * PLAUSIBLE_MAX_TEETH) * 1e6

# state vector: armed, pending crossing position (-1: none), previous sample, samples seen
_ARMED, _PENDING, _PREV, _SEEN = 0, 1, 2, 3


def EdgeState() -> np.ndarray:
    """Initial kernel state (not armed, nothing seen)."""
    return np.array([0.0, -1.0, 0.0, 0.0])


@numba.njit(cache=True, inline="always")
def _hysteresis_step(v, g, prev, low, high, level, armed, pending):
    """One sample of the edge detector: ``(armed, pending, edge)``, ``edge`` the fractional
    global sample index of a rising edge fired at this sample, else -1."""
    edge = -1.0
    if armed:
        if v < level:
            pending = -1.0
        elif pending < 0.0 and g > 0 and prev < level:
            pending = g - 1.0 + (level - prev) / (v - prev)
        if v >= high and pending >= 0.0:
            edge = pending
            armed = False
            pending = -1.0
    elif v <= low:
        armed = True
    return armed, pending, edge


@numba.njit(cache=True)
def _rising_crossings(x, low, high, level, state, out):
    """Rising-edge positions (fractional global sample index) of ``x`` into ``out``.

    Returns the count; ``state`` is updated in place.
    """
    armed = state[_ARMED] > 0.5
    pending = state[_PENDING]
    prev = state[_PREV]
    seen = state[_SEEN]
    n_out = 0
    for i in range(x.shape[0]):
        v = x[i]
        armed, pending, edge = _hysteresis_step(v, seen + i, prev, low, high, level, armed, pending)
        if edge >= 0.0:
            out[n_out] = edge
            n_out += 1
        prev = v
    state[_ARMED] = 1.0 if armed else 0.0
    state[_PENDING] = pending
    state[_PREV] = prev
    state[_SEEN] = seen + x.shape[0]
    return n_out


def extract_edges(x: ArrayLike, sample_rate_hz: float, low: float, high: float, *, level: float | None = None,
                  falling: bool = False, t0_s: float = 0.0, state: np.ndarray | None = None) -> np.ndarray:
    """Edge times of a sampled signal.

    Parameters
    ----------
    x : array_like (n,)
        The samples (any real dtype; physical units or codes).
    sample_rate_hz : float
        Sample rate, Hz; sample ``i`` (counted over all chunks) is at ``t0_s + i / fs``.
    low, high : float
        Hysteresis thresholds (``low < high``), in the units of ``x``.
    level : float, optional
        Timing threshold, default ``(low + high) / 2``.
    falling : bool
        Falling instead of rising edges.
    t0_s : float
        Time of the first sample ever (chunk 0), s.
    state : ndarray, optional
        From the previous chunk (:func:`EdgeState` for the first); updated in place.

    Returns
    -------
    t_s : ndarray float64 (m,)
        Edge times, s.

    Examples
    --------
    A 1 kHz sine sampled at 100 kS/s rises through zero at ``(2 pi k - 0.3) / (2 pi 1e3)`` s;
    the edge times are interpolated between the samples around each crossing:

    >>> t = np.arange(1000) / 1e5
    >>> x = np.sin(2 * np.pi * 1e3 * t + 0.3)
    >>> extract_edges(x, 1e5, -0.5, 0.5)[:2]
    array([0.00095225, 0.00195225])
    """
    if not low < high:
        raise ValueError(f"hysteresis needs low < high, got low={low}, high={high}")
    if sample_rate_hz <= 0:
        raise ValueError(f"sample_rate_hz must be > 0, got {sample_rate_hz}")
    level = 0.5 * (low + high) if level is None else float(level)
    if not low <= level <= high:
        raise ValueError(f"level must lie in [low, high] = [{low}, {high}], got {level}")
    v = np.ascontiguousarray(np.asarray(x, dtype=np.float64).ravel())
    if falling:
        v, low, high, level = -v, -high, -low, -level
    if state is None:
        state = EdgeState()
    elif state.shape != (4,):
        raise ValueError(f"state must have shape (4,), got {state.shape}")
    out = np.empty(v.shape[0] // 2 + 2)
    n = _rising_crossings(v, float(low), float(high), float(level), state, out)
    return t0_s + out[:n] / float(sample_rate_hz)


# auto-threshold state: the edge state, then the running range (segment count, current
# segment max/min, previous segment max/min, 1 once a full segment has been seen)
_SEG_N, _CUR_MAX, _CUR_MIN, _PREV_MAX, _PREV_MIN, _READY = 4, 5, 6, 7, 8, 9


def AutoEdgeState() -> np.ndarray:
    """Initial state of :func:`extract_edges_auto` (nothing seen)."""
    return np.array([0.0, -1.0, 0.0, 0.0, 0.0, -np.inf, np.inf, -np.inf, np.inf, 0.0])


@numba.njit(cache=True)
def _rising_crossings_auto(x, seg_len, level_frac, hyst_frac, state, out):
    """:func:`_rising_crossings` with thresholds from the running range of ``x``.

    The range is the max/min over the current and the previous segment of ``seg_len``
    samples; ``level = min + level_frac * range``, ``low/high = level -/+ hyst_frac * range``.
    No edge is taken before the first full segment. Returns the count; ``state`` is updated.
    """
    armed = state[_ARMED] > 0.5
    pending = state[_PENDING]
    prev = state[_PREV]
    seen = state[_SEEN]
    seg_n = state[_SEG_N]
    cur_max, cur_min = state[_CUR_MAX], state[_CUR_MIN]
    prev_max, prev_min = state[_PREV_MAX], state[_PREV_MIN]
    ready = state[_READY] > 0.5
    n_out = 0
    for i in range(x.shape[0]):
        v = x[i]
        g = seen + i
        if v > cur_max:
            cur_max = v
        if v < cur_min:
            cur_min = v
        seg_n += 1.0
        if ready:
            hi = max(cur_max, prev_max)
            lo = min(cur_min, prev_min)
            span = hi - lo
            level = lo + level_frac * span
            low = level - hyst_frac * span
            high = level + hyst_frac * span
            armed, pending, edge = _hysteresis_step(v, g, prev, low, high, level, armed, pending)
            if edge >= 0.0:
                out[n_out] = edge
                n_out += 1
        if seg_n >= seg_len:
            prev_max, prev_min = cur_max, cur_min
            cur_max, cur_min = -np.inf, np.inf
            seg_n = 0.0
            ready = True
        prev = v
    state[_ARMED] = 1.0 if armed else 0.0
    state[_PENDING] = pending
    state[_PREV] = prev
    state[_SEEN] = seen + x.shape[0]
    state[_SEG_N] = seg_n
    state[_CUR_MAX], state[_CUR_MIN] = cur_max, cur_min
    state[_PREV_MAX], state[_PREV_MIN] = prev_max, prev_min
    state[_READY] = 1.0 if ready else 0.0
    return n_out


def extract_edges_auto(x: ArrayLike, sample_rate_hz: float, *, level_fraction: float = 0.5, hysteresis: float = 0.1,
                       window_s: float = 0.05, falling: bool = False, t0_s: float = 0.0,
                       state: np.ndarray | None = None, look_ahead: bool = False) -> np.ndarray:
    """Edge times of a sampled signal with thresholds that follow its amplitude.

    The thresholds of :func:`extract_edges` are derived from the running range of the
    signal (max minus min over the last one to two windows of ``window_s``), so they follow
    an inductive pickup's amplitude as the speed changes, a DC offset and a slow drift:
    edges are timed at ``min + level_fraction * range`` with a hysteresis of
    ``hysteresis * range`` either side. A tooth whose peaks reach past the hysteresis
    band (an attenuated tooth of at least ``2 * hysteresis`` of full height on a bipolar
    signal) still gives its edge. No edge is taken during the first window, unless
    ``look_ahead``: ``x`` is then the whole signal, and the first window's thresholds come
    from its own range (every later window's are as without it).

    Parameters
    ----------
    x : array_like (n,)
        The samples.
    sample_rate_hz : float
    level_fraction : float
        Timing level as a fraction of the running range, in (0, 1); 0.5 suits a bipolar
        (inductive) or a full-height Hall signal.
    hysteresis : float
        Half-width of the hysteresis band, fraction of the running range, > 0.
    window_s : float
        Window of the running range, s: longer than the gap (a few tooth pitches at the
        lowest speed), shorter than the time over which the amplitude changes much.
    falling : bool
        Falling edges (for an inductive pickup: the zero crossing at the tooth centre).
    t0_s : float
        Time of the first sample ever, s.
    state : ndarray, optional
        From the previous chunk (:func:`AutoEdgeState` for the first); updated in place.
    look_ahead : bool
        ``x`` is the whole signal (no ``state``): the first window is timed on the range of its
        own samples instead of being left out (a capture of a few revolutions keeps them).

    Returns
    -------
    t_s : ndarray float64 (m,)
        Edge times, s.
    """
    if not 0.0 < level_fraction < 1.0:
        raise ValueError(f"level_fraction must lie in (0, 1), got {level_fraction}")
    if not (hysteresis > 0 and hysteresis < min(level_fraction, 1.0 - level_fraction)):
        raise ValueError(f"hysteresis must be > 0 and < min(level_fraction, 1 - level_fraction) = "
                         f"{min(level_fraction, 1.0 - level_fraction):g}, got {hysteresis}")
    if sample_rate_hz <= 0:
        raise ValueError(f"sample_rate_hz must be > 0, got {sample_rate_hz}")
    if not window_s > 0:
        raise ValueError(f"window_s must be > 0 s, got {window_s}")
    v = np.ascontiguousarray(np.asarray(x, dtype=np.float64).ravel())
    frac = float(level_fraction)
    if falling:
        v, frac = -v, 1.0 - frac
    if state is None:
        state = AutoEdgeState()
    elif state.shape != (10,):
        raise ValueError(f"state must have shape (10,), got {state.shape}")
    seg = max(2.0, round(window_s * sample_rate_hz))
    if look_ahead and v.shape[0]:
        if state[_SEEN] != 0.0:
            raise ValueError("look_ahead needs the whole signal from its first sample (a fresh state)")
        first = v[:int(seg)]
        state[_PREV_MAX], state[_PREV_MIN], state[_READY] = float(first.max()), float(first.min()), 1.0
    out = np.empty(v.shape[0] // 2 + 2)
    n = _rising_crossings_auto(v, float(seg), frac, float(hysteresis), state, out)
    return t0_s + out[:n] / float(sample_rate_hz)


@dataclass(frozen=True)
class WheelGuess:
    """What the edge periods say about a tooth wheel (:func:`detect_wheel`).

    ``teeth`` / ``missing``: the wheel (pitch positions per revolution, positions without a
    tooth); ``edges_per_rev``: the most common number of edges per revolution and ``share``
    the fraction of revolutions that show the wheel; ``gap_pitches``: the median reference
    gap period in pitches (``missing + 1`` on a perfect one-gap wheel); ``revolutions``:
    complete revolutions seen; ``wheel``: the :class:`~crankpress.wheel.Wheel`.
    """

    teeth: int
    missing: int
    edges_per_rev: int
    gap_pitches: float
    revolutions: int
    share: float
    wheel: Wheel | None = None

    @property
    def name(self) -> str:
        """The wheel's name (``"60-2"``, ``"36-2-1"`` ...)."""
        return self.wheel.name if self.wheel is not None else f"{self.teeth}-{self.missing}"

    def describe(self) -> str:
        if self.wheel is not None and not self.wheel.single_gap:
            return (f"{self.edges_per_rev} edges per revolution in a {self.wheel.name} pattern "
                    f"({self.wheel.describe()}; gaps {', '.join(str(m) for _, m in self.wheel.gaps) or 'none'}; "
                    f"{self.share:.0%} of {self.revolutions} revolutions)")
        return (f"{self.edges_per_rev} edges per revolution with a gap of {self.gap_pitches:.1f} pitches "
                f"({self.teeth}-{self.missing} wheel; {self.share:.0%} of {self.revolutions} revolutions)")


#: Fraction of gap-to-gap spans that must repeat with the wheel's period for a wheel with
#: several gaps (or an extra tooth) to be taken as detected.
PATTERN_SHARE = 0.9


def _period(seq, max_period=8):
    """Smallest period ``k`` of the integer sequence ``seq`` (matches ``seq[i] == seq[i + k]``
    for at least :data:`PATTERN_SHARE` of ``i``), or 0."""
    for k in range(1, min(max_period, seq.size // 2) + 1):
        if np.mean(seq[k:] == seq[:-k]) >= PATTERN_SHARE:
            return k
    return 0


def _period_within_one(span, count, max_period=8):
    """Smallest period ``k`` of the (span, count) pairs between gaps when a count may differ by
    one edge (a tooth beside a gap that gives no edge in some revolutions), or 0."""
    for k in range(1, min(max_period, span.size // 2) + 1):
        same = (span[k:] == span[:-k]) & (np.abs(count[k:] - count[:-k]) <= 1)
        if np.mean(same) >= PATTERN_SHARE:
            return k
    return 0


def _modal_window(seq_a, seq_c, k):
    """The most common run of ``k`` consecutive (span, count) pairs starting at a multiple of
    ``k`` phase-aligned to the first pair, and the share of windows equal to it."""
    wins = [tuple(zip(seq_a[i:i + k].tolist(), seq_c[i:i + k].tolist()))
            for i in range(0, seq_a.size - k + 1, k)]
    vals, freq = np.unique(np.array([str(w) for w in wins]), return_counts=True)
    best = vals[np.argmax(freq)]
    return next(w for w in wins if str(w) == best), float(freq.max() / len(wins)), len(wins)


def _tooth_usually_missed(win, span, count, closing_gap, k, share):
    """The window of a wheel whose tooth before one gap gives no edge in some revolutions.

    At one position of the period some windows (of the modal spans) have one edge more and
    a closing gap (``closing_gap``, pitches) one pitch shorter than the others: that tooth
    exists and was missed where it lacks (the one-gap rule of :func:`detect_wheel`, per
    gap). Returns the window with that count and the share of windows that agree with it
    (either count there, the modal one elsewhere); the modal window and its share otherwise.
    """
    n = (span.size // k) * k
    if n < 2 * k:
        return win, share
    sp, ct, cg = span[:n].reshape(-1, k), count[:n].reshape(-1, k), closing_gap[:n].reshape(-1, k)
    spans = np.array([a for a, _ in win])
    counts = np.array([c for _, c in win])
    alike = np.all(sp == spans, axis=1)
    more = alike[:, None] & (ct == counts + 1)
    cols = np.flatnonzero(more.any(axis=0))
    if cols.size != 1:
        return win, share
    j = int(cols[0])
    rest = np.delete(ct, j, axis=1) == np.delete(counts, j)
    agree = alike & np.all(rest, axis=1) & ((ct[:, j] == counts[j]) | more[:, j])
    less = agree & ~more[:, j]
    if not less.any() or abs(np.median(cg[more[:, j], j]) - (np.median(cg[less, j]) - 1.0)) >= 0.5:
        return win, share
    out = list(win)
    out[j] = (int(spans[j]), int(counts[j]) + 1)
    return tuple(out), float(agree.mean())


def _detect_pattern(t, p, nb, gaps, min_revolutions, period=0):
    """A wheel with several gaps per revolution: the spans (pitches) and tooth counts between
    consecutive gaps repeat with a period of ``k > 1`` gaps (False: they do, over fewer than
    ``min_revolutions`` revolutions; None: they do not). ``period``: take ``k`` as given (a
    capture too short to show it repeat)."""
    ends = gaps + 1  # the first tooth after each gap
    seg_t = np.diff(t[ends])
    pitch = np.array([np.median(nb[a:b]) for a, b in zip(gaps[:-1], gaps[1:])])
    span = np.round(seg_t / pitch).astype(np.int64)
    count = np.diff(gaps)
    k = period or _period(span * 1000 + count)
    if k <= 1:
        k = _period_within_one(span, count)  # a count varies by one: a tooth beside a gap often missed
        if k <= 1:
            return None
    if span.size < k:
        return None
    win, share, revs = _modal_window(span, count, k)
    if revs < min_revolutions:
        return False  # several gaps per revolution, but too few revolutions to tell the wheel
    win, share = _tooth_usually_missed(win, span, count, p[gaps[1:]] / nb[gaps[1:]], k, share)
    pres, pos = [], 0
    for a, c in win:
        if not 0 < c < a:
            return None
        pres += list(range(pos, pos + c))
        pos += a
    try:
        wheel = Wheel.from_layout(pos, pres)
    except WheelError:
        return None
    gap_pitches = float(np.median(p[gaps] / nb[gaps]))
    return WheelGuess(wheel.positions, wheel.missing, wheel.n_teeth, gap_pitches, revs, share, wheel)


def _detect_extra_tooth(t, p, nb, min_revolutions):
    """An ``N+1`` wheel: one pair of half-pitch periods per revolution, ``N + 1`` edges apart."""
    short = np.flatnonzero((p < 0.7 * nb) & (np.concatenate([p[1:], [np.inf]]) < 0.7 * nb))
    if short.size < min_revolutions + 1:
        return None
    counts = np.diff(short)
    vals, freq = np.unique(counts, return_counts=True)
    edges, share = int(vals[np.argmax(freq)]), float(freq.max() / counts.size)
    if share < PATTERN_SHARE:
        return None
    try:
        wheel = Wheel.from_pattern(f"{edges - 1}+1")
    except WheelError:
        return None
    return WheelGuess(wheel.positions, wheel.missing, wheel.n_teeth, 1.0, int(counts.size), share, wheel)


#: A span between gaps (in pitches) is one of the wheel's when it recurs in at least this
#: fraction of the gap-to-gap spans (a wheel with up to 8 gaps per revolution: 1 / 8 each);
#: a span seen in under half of that is a defect's (:func:`split_gaps`).
SPAN_SHARE = 1.0 / 8


def split_gaps(t: np.ndarray, nb: np.ndarray, gaps: np.ndarray) -> np.ndarray:
    """The gaps without those that a missing edge made inside a run of teeth.

    A tooth edge lost in the middle of a run doubles one period, which looks like a gap and
    splits the span between two of the wheel's gaps in two. Such a gap is dropped when the
    spans (in pitches) on either side are both rare (each in under ``SPAN_SHARE / 2`` of the
    spans) and together make a common one (at least :data:`SPAN_SHARE`): the revolution then
    shows one edge fewer (a local defect, flagged by the synchronisation) and the spans
    after it keep their phase, so the pattern is the one most revolutions agree on. The one
    rule for every wheel detection (:func:`detect_wheel`).
    """
    if gaps.size < 4:
        return gaps
    first = gaps + 1  # the first tooth after each gap
    pitch = np.array([np.median(nb[a:b]) for a, b in zip(gaps[:-1], gaps[1:])])
    span = np.round(np.diff(t[first]) / pitch).astype(np.int64)
    vals, freq = np.unique(span, return_counts=True)
    share = dict(zip(vals.tolist(), (freq / span.size).tolist()))
    rare = np.array([share[s] < SPAN_SHARE / 2 for s in span.tolist()])
    keep = np.ones(gaps.size, dtype=bool)
    i = 0
    while i < span.size - 1:
        if rare[i] and rare[i + 1] and share.get(int(span[i] + span[i + 1]), 0.0) >= SPAN_SHARE:
            keep[i + 1] = False  # the gap between spans i and i + 1
            i += 2
        else:
            i += 1
    return gaps[keep]


@dataclass(frozen=True)
class WheelDoubt:
    """Why :func:`detect_wheel` tells no wheel: ``reason`` (a sentence) and the wheels the edges
    fit (``fits``, names; more than one: they would give different angles)."""

    reason: str
    fits: tuple[str, ...] = ()
    #: Whether the capture holds too few revolutions for detection (the edges may fit a wheel).
    too_short: bool = False


#: Share of the stretches between consecutive gaps that must span the same number of pitches for
#: the edges to be read as a one-gap wheel (one gap per revolution; a few defects allowed).
ONE_GAP_SHARE = 0.75


def _too_short(t, min_revolutions, what):
    """Why a capture tells no wheel: ``what`` it shows, and the wheels it fits when read from a
    single revolution (:func:`detect_wheel` with ``min_revolutions=1``); a one-gap reading whose
    stretches between gaps differ also fits a wheel with two gaps per revolution (18-1, 36-2-1)."""
    fits = []
    short = detect_wheel(t, min_revolutions=1) if min_revolutions > 1 else None
    if short is not None:
        fits.append(short.name)
        p = np.diff(t)
        nb = _neighbour_pitch(p)
        gaps = split_gaps(t, nb, np.flatnonzero(p > 1.4 * nb))
        if short.wheel is not None and short.wheel.single_gap and gaps.size >= 3 and np.ptp(np.diff(gaps)) > 0:
            two = _detect_pattern(t, p, nb, gaps, 0, period=2)
            if two is not None and two is not False and two.name not in fits and two.teeth <= PLAUSIBLE_MAX_TEETH:
                fits.append(two.name)
    fit = ("; the edges fit " + " and ".join(fits) + (", which give different angles" if len(fits) > 1 else "")
           if fits else "")
    return WheelDoubt(f"{what} in {t.size} edges: too few revolutions to tell the wheel (detection needs "
                      f"{min_revolutions}){fit}", tuple(fits), too_short=True)


def detect_wheel(t_s: ArrayLike, *, min_revolutions: int = 3,
                 why: list[WheelDoubt] | None = None) -> WheelGuess | None:
    """The wheel of a tooth signal from its edge times (None if unclear).

    A gap is a period more than 1.4 times both its neighbours' median over the 8 periods
    around it (a single missing tooth doubles the period); a gap that a missing edge made
    inside a run of teeth is not one (:func:`split_gaps`). When the angle spans between
    consecutive gaps (in pitches) and the edges between them repeat with a period of
    several gaps, over at least ``min_revolutions`` revolutions and in
    :data:`PATTERN_SHARE` of them, the wheel has several gaps (36-2-1, 36-2-2-2 ...) and its
    layout is what one period shows; a tooth beside one of the gaps that gives no edge in
    some revolutions (one edge fewer there, the gap one pitch longer) is counted as present.
    A signal without gaps but with one pair of half-pitch
    periods per revolution is an ``N+1`` wheel. Otherwise, one gap: the edges between
    consecutive gaps are counted, and ``teeth`` is the revolution time divided by the
    median pitch (rounded), so a tooth beside the gap that is lost or split does not change
    it. When some revolutions have one edge more than the most common count and a gap one
    pitch shorter, the tooth beside the gap is taken as present but usually missed.
    Needs ``min_revolutions`` complete revolutions.
    """
    t = np.asarray(t_s, dtype=np.float64)
    def say(reason, fits=(), too_short=False):
        if why is not None:
            why.append(reason if isinstance(reason, WheelDoubt) else WheelDoubt(reason, tuple(fits), too_short))

    if t.size < 16:
        say(f"only {t.size} edges, too few to tell a wheel")
        return None
    p = np.diff(t)
    nb = _neighbour_pitch(p)
    gaps = split_gaps(t, nb, np.flatnonzero(p > 1.4 * nb))  # period index i: t[i] -> t[i + 1]
    if gaps.size < min_revolutions + 1:
        extra = _detect_extra_tooth(t, p, nb, min_revolutions)
        if extra is None and gaps.size >= 2:
            say(_too_short(t, min_revolutions, f"{gaps.size - 1} stretch{'es' if gaps.size > 2 else ''} between gaps"))
        elif extra is None:
            say(f"{gaps.size} gaps in {t.size} edges: no pattern of gaps to tell a wheel by")
        return extra
    multi = _detect_pattern(t, p, nb, gaps, min_revolutions)
    if multi is False:
        say(_too_short(t, min_revolutions, "a pattern of several gaps seen"))
        return None
    if multi is not None:
        return multi
    counts = np.diff(gaps)  # edges per revolution (gap to gap)
    if np.any(counts < 2):  # gaps one tooth apart: not a one-gap wheel (too little of a pattern)
        if t.size < min_revolutions * PLAUSIBLE_MAX_TEETH:  # a short capture: a wheel with several gaps?
            say(_too_short(t, min_revolutions, "gaps one tooth apart (a wheel with several gaps?) seen"))
        else:
            say("gaps one tooth apart, not a pattern of whole revolutions")
        return None
    span = counts - 1 + np.round(p[gaps[1:]] / nb[gaps[1:]])  # pitches from gap to gap
    vals, freq = np.unique(span, return_counts=True)
    if freq.max() < ONE_GAP_SHARE * span.size:  # stretches of different lengths: not one gap per revolution
        say(_too_short(t, min_revolutions, "stretches between gaps of " + " and ".join(
            f"{v:g}" for v in vals.tolist()) + " pitches (so not one gap per revolution)"))
        return None
    rev_t = t[gaps[1:] + 1] - t[gaps[:-1] + 1]
    vals, freq = np.unique(counts, return_counts=True)
    edges = int(vals[np.argmax(freq)])
    share = float(freq.max() / counts.size)
    pitch = np.array([np.median(p[a + 1:b]) for a, b in zip(gaps[:-1], gaps[1:])])
    teeth = int(np.round(np.median(rev_t / pitch)))
    gap_rev = p[gaps[1:]] / nb[gaps[1:]]  # the gap closing each revolution, in pitches
    gap_pitches = float(np.median(gap_rev[counts == edges]))
    more = counts == edges + 1
    if more.any() and abs(np.median(gap_rev[more]) - (gap_pitches - 1.0)) < 0.5:
        # some revolutions have one edge more and a gap one pitch shorter: the tooth beside
        # the gap is usually missed (attenuated), so the wheel has one tooth more
        edges, gap_pitches = edges + 1, float(np.median(gap_rev[more]))
        share = float(np.mean(more | (counts == edges - 1)))
    missing = teeth - edges
    if teeth < 8 or not 1 <= missing <= teeth // 4:
        say(f"{edges} edges between gaps of {gap_pitches:.1f} pitches on {teeth} pitch positions: not a "
            "missing-tooth wheel")
        return None
    if np.any(counts != counts[0]) and counts.size < 2 * min_revolutions:
        # revolutions of two kinds in turn, too few to tell: one gap with the tooth beside it often
        # missed (an 18-1), or two gaps per revolution (a 36-2-1) - different angles
        two = _detect_pattern(t, p, nb, gaps, 0, period=2)
        if (two is not None and two is not False and two.wheel != Wheel.missing_tooth(teeth, missing)
                and two.teeth <= PLAUSIBLE_MAX_TEETH):  # (a wheel of up to 60 positions: not two revolutions of one)
            say(f"{counts.size} stretches between gaps of {' and '.join(str(c) for c in np.unique(counts))} edges "
                f"in {t.size} edges: too few revolutions to tell the wheel (detection needs {min_revolutions}); "
                f"the edges fit {teeth}-{missing} (the tooth before its gap often missed) and {two.name}, which give "
                "different angles", (f"{teeth}-{missing}", two.name), too_short=True)
            return None
    return WheelGuess(teeth, missing, edges, gap_pitches, int(counts.size), share,
                      Wheel.missing_tooth(teeth, missing))


def _neighbour_pitch(p, w=4):
    """Median of the ``2 w`` periods around each period (the local pitch)."""
    pad = np.pad(p, w, mode="edge")
    win = np.lib.stride_tricks.sliding_window_view(pad, 2 * w + 1)
    return np.median(np.delete(win, w, axis=1), axis=1)


def merge_split_teeth(t_s: ArrayLike, fraction: float = 0.6) -> tuple[np.ndarray, int]:
    """Merge the two edges of a split tooth beside the gap into one, at their midpoint.

    A pair of edges closer than ``fraction`` of the local pitch (median of the periods
    around it) counts as one split tooth only when it borders the gap (the period just
    before or after the pair is longer than 1.4 local pitches); anywhere else it is left
    for the synchronisation to flag. Returns the edge times and the number of pairs merged.
    """
    t = np.asarray(t_s, dtype=np.float64)
    if t.size < 16:
        return t, 0
    p = np.diff(t)
    nb = _neighbour_pitch(p)
    gap = p > 1.4 * nb
    short = p < fraction * nb
    nxt = np.concatenate([gap[1:], [False]])
    prv = np.concatenate([[False], gap[:-1]])
    pair = np.flatnonzero(short & (nxt | prv))  # period i: edges i and i + 1
    if pair.size == 0:
        return t, 0
    out = t.copy()
    out[pair] = 0.5 * (t[pair] + t[pair + 1])
    return np.delete(out, pair + 1), int(pair.size)


def find_gaps(t_s: ArrayLike, missing: int = 2, ratio: float | None = None, *,
              wheel: Wheel | None = None) -> np.ndarray:
    """Flag the first tooth after each gap (uint8, 1 = after a gap, as the ratio sees it).

    A tooth follows a gap when its period exceeds ``ratio`` times the previous period
    (default ``1 + missing / 2``: 2.0 for a 60-2 wheel whose gap period is 3x; with
    ``wheel``, its :attr:`~crankpress.wheel.SyncTables.threshold`, so every tooth the wheel's
    sync looks for is flagged). The first tooth (no previous period) is never flagged.
    """
    t = np.asarray(t_s, dtype=np.float64)
    if ratio is None:
        ratio = 1.0 + missing / 2.0 if wheel is None else wheel.sync_tables.threshold
    gap = np.zeros(t.shape[0], dtype=np.uint8)
    if t.shape[0] >= 3:
        p = np.diff(t)
        gap[2:] = p[1:] > ratio * p[:-1]
    return gap


def _ticks(t_s, timebase_hz, bits):
    """``floor(t_s * timebase_hz)`` modulo ``2**bits``; a time that is a whole number of ticks up to
    float64 rounding (``k / timebase_hz`` read back: within 4 ulps of ``k``) is that tick, not the one
    before it (a plain floor takes 6.5 % of the times ``k / 80e6`` to ``k - 1``): the edges of a
    counter, or of an edge list printed at the timer's resolution, keep their ticks."""
    x = np.asarray(t_s, dtype=np.float64) * timebase_hz
    r = np.rint(x)
    k = np.where(np.abs(x - r) <= 4.0 * np.spacing(np.abs(r)), r, np.floor(x))
    return (k.astype(np.int64) % (1 << bits)).astype(np.uint32)


def tooth_block(t_s: ArrayLike, gap: ArrayLike, *, channel: str = "crank", teeth: int = 60, missing: int = 2,
                timer_hz: float = 80e6, bits: int = 32, first_tooth: int = 0,
                wheel: Wheel | None = None) -> ToothBlock:
    """A :class:`ToothBlock` from tooth edge times (s): ticks of a virtual ``timer_hz`` timer
    started at t = 0 (the resolution of the interpolated edges, not a conversion). ``wheel``
    (any :class:`~crankpress.wheel.Wheel`) replaces ``teeth`` / ``missing``; a one-gap wheel is
    stored as ``teeth`` / ``missing`` alone, as before the pattern existed."""
    t = np.asarray(t_s, dtype=np.float64)
    pattern = ""
    if wheel is not None:
        teeth, missing = wheel.positions, wheel.missing
        pattern = "" if wheel.single_gap else wheel.name
    return ToothBlock(channel, float(timer_hz), int(bits), int(first_tooth),
                      _ticks(t, timer_hz, bits), np.asarray(gap, dtype=np.uint8), int(teeth),
                      int(missing), float(t[0]) if t.size else 0.0, pattern)


def counter_block(t_s: ArrayLike, *, channel: str = "deg", timebase_hz: float = 80e6, bits: int = 32,
                  first_edge: int = 0) -> CounterBlock:
    """An edge-timestamp :class:`CounterBlock` from encoder edge times (s)."""
    t = np.asarray(t_s, dtype=np.float64)
    return CounterBlock(channel, CounterKind.EDGE_TIMESTAMP, float(timebase_hz), int(bits),
                        int(first_edge), _ticks(t, timebase_hz, bits),
                        float(t[0]) if t.size else 0.0)


def transitions(rising_s: ArrayLike, falling_s: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """Rising and falling edge times merged into one transition list: ``(t_s, level)``,
    ``level`` (bool) the level after each transition, in time order."""
    r, f = np.asarray(rising_s, dtype=np.float64), np.asarray(falling_s, dtype=np.float64)
    t = np.concatenate([r, f])
    order = np.argsort(t, kind="stable")
    return t[order], np.concatenate([np.ones(r.size, bool), np.zeros(f.size, bool)])[order]


def close_edges(edges_s: ArrayLike, where: str) -> tuple[np.ndarray, str]:
    """Edges of an unfiltered encoder train (``glitch_us`` not stated) that follow the one before
    within :data:`GLITCH_FRACTION` of the median period: double edges, kept, but each a revolution
    of one mark too many that processing excludes. Returns their times and a note (empty without
    any) saying how many and the ``glitch_us`` that drops them (below that fraction of the period)."""
    e = np.asarray(edges_s, dtype=np.float64)
    if e.size < 3:
        return e[:0], ""
    dt = np.diff(e)
    med = float(np.median(dt))
    close = np.flatnonzero(dt < GLITCH_FRACTION * med) + 1
    if not close.size:
        return e[:0], ""
    width_us = GLITCH_FRACTION * med * 1e6
    unit = 10.0 ** math.floor(math.log10(width_us))
    suggest = math.floor(width_us / unit) * unit  # one digit, rounded down: below the fraction
    return e[close], (f"{where}: {close.size} edges follow the one before within {GLITCH_FRACTION:g} of the median "
                      f"period ({med * 1e6:.3g} us; the closest {dt[close - 1].min() * 1e6:.3g} us after): double "
                      f"edges? kept (an encoder train is filtered only with a stated glitch_us), each excludes its "
                      f"revolution; set glitch_us = {suggest:g} in [{where}] to drop them")


def double_edge_markers(times_s: np.ndarray, where: str, topic: str) -> list:
    """A ``double_edge`` Marker in ``/events`` per edge :func:`close_edges` found (kept, flagged)."""
    return [Marker(float(t), "double_edge", f"{where}: an edge within {GLITCH_FRACTION:g} of the median period "
                   "after the one before, kept (no glitch_us stated)", topic, {}) for t in times_s]


def drop_glitches(t_s: ArrayLike, level: ArrayLike, width_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The transitions of a two-level signal without its glitches.

    A glitch is a burst of transitions each less than ``width_s`` after the one before: a
    pulse or a dip narrower than ``width_s``, or a double edge (an edge that bounces). A
    burst that leaves the level as it found it (an even number of transitions) is dropped
    whole; one that changes it keeps its first transition, so the edge is timed where it
    began. Nothing else is changed.

    Parameters
    ----------
    t_s : array_like (n,)
        Transition times, s, increasing.
    level : array_like of bool (n,)
        The level after each transition (alternating).
    width_s : float
        The glitch width, s; 0 keeps everything.

    Returns
    -------
    t_s, level : ndarray (m,)
        The kept transitions.
    glitch_s : ndarray (k,)
        Time of the first transition of each glitch (one per burst), s.

    Examples
    --------
    A pulse at 1 ms with a 3 us bounce at its rising edge, and a 2 us spike at 2 ms:

    >>> t = np.array([1e-3, 1.0015e-3, 1.003e-3, 1.5e-3, 2e-3, 2.002e-3])
    >>> kept, lv, glitches = drop_glitches(t, [1, 0, 1, 0, 1, 0], 10e-6)
    >>> kept, lv, glitches
    (array([0.001 , 0.0015]), array([ True, False]), array([0.001, 0.002]))
    """
    t = np.asarray(t_s, dtype=np.float64)
    lv = np.asarray(level, dtype=bool)
    if t.shape != lv.shape:
        raise ValueError(f"t_s has shape {t.shape}, level {lv.shape}")
    if t.size == 0 or not width_s > 0:
        return t, lv, np.zeros(0)
    start = np.concatenate([[True], np.diff(t) >= width_s])
    starts = np.flatnonzero(start)
    size = np.diff(np.concatenate([starts, [t.size]]))
    keep = starts[size % 2 == 1]
    return t[keep], lv[keep], t[starts[size > 1]]


def gap_quality(t_s: ArrayLike, missing: int, tolerance: float = 1.5,
                gap_tolerance: float = 5.0 / 3.0) -> tuple[int, int]:
    """``(clean, gaps)``: of the stretches between two gaps in the edge times (revolutions, on
    a clean wheel), how many end in a clean gap.

    A revolution is clean when it holds the most common number of edges and the ratio of
    each period to the one before lies within ``tolerance`` of its expected value (1,
    ``missing + 1`` into the first tooth after the gap, ``1 / (missing + 1)`` after it), and
    within ``gap_tolerance`` at the gap and the teeth beside it; the same rule the
    synchronisation applies, so it tells which edge of a wheel's teeth gives the usable
    revolutions. Gaps are found as in :func:`detect_wheel`.
    """
    t = np.asarray(t_s, dtype=np.float64)
    if t.size < 16:
        return 0, 0
    p = np.diff(t)
    gaps = np.flatnonzero(p > 1.4 * _neighbour_pitch(p))  # period i ends at edge i + 1, tooth 0
    if gaps.size < 2:
        return 0, 0
    counts = np.diff(gaps)
    vals, freq = np.unique(counts, return_counts=True)
    edges = int(vals[np.argmax(freq)])
    q = np.concatenate([[1.0], p[1:] / p[:-1]])  # ratio of period i to period i - 1
    expect = np.ones(p.size)
    expect[gaps] = missing + 1.0
    after = gaps + 1
    expect[after[after < p.size]] = 1.0 / (missing + 1.0)
    tol = np.full(p.size, float(tolerance))
    for k in (-1, 0, 1):
        i = gaps + k
        tol[i[(i >= 0) & (i < p.size)]] = max(tolerance, gap_tolerance)
    bad = np.abs(np.log(q / expect)) > np.log(tol)
    bad[0] = False
    clean = 0
    for a, b, n in zip(gaps[:-1], gaps[1:], counts):  # periods a+1 .. b: the revolution and its closing gap
        clean += int(n == edges and not bad[a + 1:b + 1].any())
    return clean, int(counts.size)
