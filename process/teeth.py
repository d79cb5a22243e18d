"""The production-wheel path: 60-2 tooth times -> missing-tooth sync -> revolutions.

A production crank wheel carries ``teeth - missing`` teeth (58 on a 60-2 wheel) at a
nominal pitch of ``360 / teeth`` deg, with a gap of ``missing + 1`` pitches after the last
one. The ECU (or a capture board) latches every tooth with a free-running timer and
numbers the teeth it sends (:class:`~crankpress.recording.blocks.ToothBlock`; over CAN,
:mod:`crankpress.acquire.can_stream`). This stage

* unwraps the timer into int64 ticks since the first tooth (wrap-safe);
* finds the gap twice, independently: from the ``gap`` flags the device sends, and from
  the interval ratio (the interval into the first tooth after the gap is ``missing + 1``
  = 3 pitches, so ``dt[i] / dt[i-1] > 1 + missing / 2`` = 2, :func:`gap_ratio`);
* synchronises on the first tooth where both agree, and from then on counts teeth by
  their sequence numbers: revolution ``r`` holds the teeth ``seq0 + 58 r .. + 57``
  (tooth 0 = the first tooth after the gap) and ends at the next tooth 0;
* checks every tooth of every revolution, including the closing tooth 0 of the next:
  flag and ratio must both say "gap" exactly at tooth 0, every interval must lie within
  ``GLITCH_RATIO`` of its expected ratio to the previous one (3 at tooth 0, 1/3 at tooth
  1, else 1), and no tooth may be lost (a gap in the sequence numbers). A revolution
  that fails is flagged with the reason and excluded; it is never repaired. A fault on a
  tooth 0 touches the revolutions on both sides of it; any other fault, exactly one.
* flags a tooth after a gap that gave no edge (both revolutions around it for tooth 0): a gap
  one pitch too long (its ratio nearer that than its own) after a tooth whose interval is regular
  within :data:`REGULAR_BEFORE_GAP` (the next tooth would be taken for it, every later tooth a
  pitch off);
* resynchronises when flag and ratio agree on a gap at an unexpected tooth (the device
  missed or added an edge) that lies at most :data:`MAX_RESYNC_SHIFT` teeth from where the last
  clean revolution's count puts a gap of its size: the revolutions around the slip are flagged
  and the revolution count is kept. A gap further off (a missed edge's doubled interval) is a
  fault of its revolution; the count moves there only when the next gap agrees.
* tolerates real wheels beside the gap: the ratios at the last tooth before the gap, at
  tooth 0 and at tooth 1 may lie ``GAP_TOLERANCE`` (1.8) from nominal, and a revolution
  whose gap comes one edge early, one pitch longer, with no other fault, is kept without
  its last tooth (an attenuated tooth that gave no edge; ``mark_ticks`` holds -1 there).

The output is a :class:`~crankpress.process.revolutions.Revolutions` with
``mark_ticks[i, p]`` the time of tooth ``p`` (int64 ticks since the first tooth), so the
encoder path's kinematics stage runs on it unchanged (:func:`tooth_kinematics_init`).

Any wheel (:class:`crankpress.wheel.Wheel`: several gaps, an extra tooth, a list of tooth
angles; ``ToothBlock.pattern``) goes through the same kernel (:func:`_sync_wheel`) on its
per-tooth tables (:attr:`~crankpress.wheel.Wheel.sync_tables`): the expected ratio of every
tooth, which teeth follow a gap (flagged by the device, ratio above the wheel's threshold),
which lie beside an irregular interval (the wider tolerance), and how tooth 0 is told from
the other gaps - by its ratio, and with gaps of one size by the teeth since the previous
gap. A slip resynchronises on the nearest place of a gap of the same size. On a 60-2 wheel the tables
are the constants above, so the results are those of the one-gap kernel.

Stage contract: ``teeth_step(state, block) -> (state, Revolutions)``, pure; the output
does not depend on how the tooth stream is split into blocks.

Limitation: unwrapping assumes less than one timer period between consecutive received
teeth (24-bit classic CAN frames at 10 MHz: 1.68 s); a longer loss cannot be bridged.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numba
import numpy as np

from ..recording.blocks import ToothBlock
from ..wheel import Wheel
from .calibration import EncoderCalibration
from .edges import _unwrap
from .kinematics import KinematicsState, kinematics_init
from .order_filter import ORDER_FILTER_CUTOFF_ORDER
from .revolutions import Revolutions
from .state import evolve

if TYPE_CHECKING:
    from .tooth_calibration import ToothCalibration

__all__ = ["TeethState", "teeth_init", "teeth_step", "teeth_reason", "tooth_kinematics_init",
           "GAP_RATIO", "GLITCH_RATIO", "GAP_TOLERANCE", "MAX_RESYNC_SHIFT", "REGULAR_BEFORE_GAP", "gap_ratio",
           "resync_shift",
           "ToothStreamError"]

#: An interval longer than this factor times the previous one is the gap (3x nominal).
GAP_RATIO = 2.0


def gap_ratio(missing: int) -> float:
    """The gap threshold of a wheel with ``missing`` teeth: halfway between a tooth pitch
    and the gap's ``missing + 1`` pitches (:data:`GAP_RATIO` on a 60-2 wheel, 1.5 on a 36-1)."""
    return 1.0 + 0.5 * missing
#: An interval ratio further than this factor from its expected value is a glitch.
GLITCH_RATIO = 1.5
#: Beside a gap (the tooth before it, the two after it) the teeth of real wheels are machined
#: or magnetised differently: their ratios may lie this factor from nominal. A pickup's tooth
#: before the gap moves from revolution to revolution (60-2 gap ratios of 2.5-5 instead of 3),
#: and a few-cylinder engine's speed ripple adds its own few per cent (a 36-2-1 wheel on a
#: three-cylinder at 2400 rpm with a 2 % ripple: 5.04 where the tooth alone gives 5.0), so
#: the tolerance reaches 3 x 1.8 = 5.4.
GAP_TOLERANCE = 1.8

# fault codes of a revolution (the first fault found is reported)
OK, LOST, FLAG, RATIO, GLITCH, NONINC, SLIP, GAP_OFF, NO_TOOTH0 = 0, 1, 2, 3, 4, 5, 6, 7, 8
#: How close to its expected ratio the interval into the tooth before the gap must lie for a gap
#: one pitch too long to mean that tooth 0 gave no edge (rather than that tooth coming early: a
#: real wheel's tooth before the gap moves, and a gap ratio of 3.5 needs it 0.1 pitch early).
REGULAR_BEFORE_GAP = 1.05
#: A gap where the count expects none resynchronises the count at once only when it lies at most
#: this many teeth from a place of a gap of its size (edges missed or added since the count was
#: last right); a gap further off (a missed edge's doubled interval looks like a gap of one) is a
#: fault of its revolution, and the count moves there only when the next such gap confirms it.
MAX_RESYNC_SHIFT = 4

# carry layout (int64): previous two teeth (seq, ticks), tooth 0 of revolution 0 (may be negative
# after a resynchronisation near the stream's start), current revolution, counts of slips and of
# revolutions kept without the tooth beside the gap, the last gap seen before sync, whether the
# count is synchronised, the last gap too far off to resynchronise on (seq, implied phase), and the
# tooth 0 of revolution 0 as the last count that closed a clean revolution put it, the third
# tooth back (seq, ticks)
(C_S1, C_T1, C_S2, C_T2, C_SEQ0, C_REV, C_CODE, C_POS, C_NHAVE, C_SLIPS, C_BESIDE, C_EV, C_SYNC,
 C_FAR, C_FAR_PHASE, C_TRUST, C_S3, C_T3) = range(18)
N_CARRY = 18


class ToothStreamError(ValueError):
    """Tooth blocks that cannot belong to one stream (overlap, wrong wheel)."""


@dataclass(frozen=True)
class TeethState:
    """Carried between tooth blocks (pass it back in; never mutated).

    ``carry`` holds the previous two teeth, the sync (``seq0``: sequence number of tooth
    0 of revolution 0, -1 before sync) and the open revolution's fault; ``row`` the ticks
    of the open revolution's teeth (-1 where not yet seen or lost).
    """

    teeth: int = 60
    missing: int = 2
    timer_hz: float | None = None
    bits: int | None = None
    origin_raw: int | None = None  # raw timer value of the first tooth (= tick 0)
    last_raw: int = 0
    last_ticks: int = 0
    next_tooth: int = -1  # expected sequence number of the next tooth (-1: none seen)
    carry: np.ndarray = field(default_factory=lambda: _fresh_carry())
    carry_x: float = 0.0  # ratio that caused the open revolution's fault
    row: np.ndarray = field(default_factory=lambda: np.full(58, -1, np.int64))
    wheel: Wheel | None = None  # None: the teeth - missing wheel with one gap

    @property
    def crank_wheel(self) -> Wheel:
        """The wheel (:class:`~crankpress.wheel.Wheel`) the stage synchronises on."""
        return self.wheel if self.wheel is not None else Wheel.missing_tooth(self.teeth, self.missing)

    @property
    def present(self) -> int:
        """Teeth per revolution (58 on a 60-2 wheel)."""
        return self.teeth - self.missing

    @property
    def synced(self) -> bool:
        return int(self.carry[C_SYNC]) == 1

    @property
    def slips(self) -> int:
        """Resynchronisations so far (the wheel count slipped)."""
        return int(self.carry[C_SLIPS])

    @property
    def missed_beside_gap(self) -> int:
        """Revolutions kept although the tooth before the gap gave no edge."""
        return int(self.carry[C_BESIDE])


def _fresh_carry() -> np.ndarray:
    c = np.zeros(N_CARRY, np.int64)
    c[[C_S1, C_S2, C_S3, C_SEQ0, C_EV, C_FAR, C_FAR_PHASE]] = (-10, -10, -10, -1, -1, -1, -1)
    return c


def teeth_init(teeth: int = 60, missing: int = 2, *, wheel: Wheel | None = None) -> TeethState:
    """Fresh state for a ``teeth - missing`` wheel (default 60-2), or for ``wheel`` (any
    :class:`~crankpress.wheel.Wheel`; ``teeth`` / ``missing`` are then its positions and
    missing positions)."""
    if wheel is not None:
        w = wheel if not wheel.single_gap else None
        return TeethState(teeth=wheel.positions, missing=wheel.missing, wheel=w,
                          row=np.full(wheel.n_teeth, -1, np.int64))
    if not (teeth >= 8 and 1 <= missing <= teeth // 4):
        raise ValueError(f"need teeth >= 8 and 1 <= missing <= teeth/4, got {teeth}-{missing}")
    return TeethState(teeth=teeth, missing=missing, row=np.full(teeth - missing, -1, np.int64))


def resync_shift(wheel: Wheel) -> int:
    """How far (teeth) a gap may lie from its place on ``wheel`` for the count to resynchronise on
    it at once: :data:`MAX_RESYNC_SHIFT`, less on a wheel whose gaps of one size lie so close that
    a shift that large could take one for another (under half their distance)."""
    tb = wheel.sync_tables
    n = wheel.n_teeth
    nearest = n
    for k in np.unique(tb.event_class[tb.event_class >= 0]):
        q = np.flatnonzero(tb.event_class == k)
        if q.size > 1:
            d = np.diff(np.concatenate([q, [q[0] + n]]))
            nearest = min(nearest, int(d.min()))
    return max(0, min(MAX_RESYNC_SHIFT, (nearest - 1) // 2))


@numba.njit(cache=True, nogil=True)
def _tooth_fault(p, g, have_ratio, ratio, d1, exp_ratio, event, wide, threshold, glitch_ratio):
    """Fault code of one tooth at wheel position ``p`` (0 = first after the reference gap)."""
    if have_ratio and d1 <= 0:
        return NONINC
    ev = event[p] == 1
    if (g == 1) != ev:
        return FLAG
    if have_ratio:
        if (ratio > threshold) != ev:
            return RATIO
        tol = glitch_ratio
        if wide[p] == 1:
            tol = max(glitch_ratio, GAP_TOLERANCE)
        x = ratio / exp_ratio[p]
        if x > tol or x < 1.0 / tol:
            return GLITCH
    return OK


@numba.njit(cache=True, nogil=True)
def _classify(x, class_ratio):
    """Index of the expected gap ratio nearest to ``x`` (in log)."""
    best, k = np.inf, 0
    for j in range(class_ratio.shape[0]):
        d = abs(np.log(x / class_ratio[j]))
        if d < best:
            best, k = d, j
    return k


@numba.njit(cache=True, nogil=True)
def _emit(c, cx, row, end, out_i, index, start, stop, code, pos, xr, n_have, marks):
    """Close the open revolution into output row ``out_i``."""
    index[out_i] = c[C_REV]
    start[out_i] = row[0]
    stop[out_i] = end
    code[out_i] = c[C_CODE]
    pos[out_i] = c[C_POS]
    xr[out_i] = cx[0]
    n_have[out_i] = c[C_NHAVE]
    if c[C_CODE] == OK:
        for k in range(row.shape[0]):
            marks[out_i, k] = row[k]
    return out_i + 1


@numba.njit(cache=True, nogil=True)
def _open(c, cx, row, rev, f, p, x):
    """Start revolution ``rev`` with fault ``f`` (at tooth ``p``, ratio ``x``)."""
    c[C_REV] = rev
    c[C_CODE] = f
    c[C_POS] = p
    cx[0] = x
    c[C_NHAVE] = 0
    for k in range(row.shape[0]):
        row[k] = -1


@numba.njit(cache=True, nogil=True)
def _sync_teeth(seq, ticks, gap, n_missing, gap_ratio, glitch_ratio, c, cx, row,
                index, start, stop, code, pos, xr, n_have, marks):
    """:func:`_sync_wheel` on a ``teeth - missing`` wheel with one gap (``row.shape[0]`` teeth)."""
    n_rev = row.shape[0]
    exp_ratio = np.ones(n_rev)
    exp_ratio[0] = n_missing + 1.0
    exp_ratio[1] = 1.0 / (n_missing + 1.0)
    event = np.zeros(n_rev, np.uint8)
    event[0] = 1
    wide = np.zeros(n_rev, np.uint8)
    wide[0] = wide[1] = wide[n_rev - 1] = 1
    ev_class = np.full(n_rev, -1, np.int64)
    ev_class[0] = 0
    ev_count = np.full(n_rev, -1, np.int64)
    ev_count[0] = n_rev
    class_ratio = np.array([n_missing + 1.0])
    return _sync_wheel(seq, ticks, gap, exp_ratio, event, wide, ev_class, ev_count, class_ratio, False,
                       gap_ratio, n_missing + 2.0, glitch_ratio, min(MAX_RESYNC_SHIFT, (n_rev - 1) // 2), c, cx, row,
                       index, start, stop, code, pos, xr, n_have, marks)


@numba.njit(cache=True, nogil=True)
def _sync_wheel(seq, ticks, gap, exp_ratio, event, wide, ev_class, ev_count, class_ratio, need_count,
                threshold, beside_ratio, glitch_ratio, max_shift, c, cx, row,
                index, start, stop, code, pos, xr, n_have, marks):
    """Gap sync and revolution checks over consecutive received teeth, any wheel.

    ``seq`` / ``ticks`` / ``gap``: sequence numbers (increasing, gaps = lost teeth),
    int64 ticks and device gap flags. The wheel enters as the per-tooth tables of
    :class:`~crankpress.wheel.SyncTables` (``exp_ratio`` .. ``beside_ratio``); ``max_shift``: the
    farthest a gap may lie from its place to resynchronise on at once (:func:`resync_shift`). ``c`` / ``cx``
    / ``row`` carry the state (updated in place). Completed revolutions go to the output
    rows; returns their number.
    """
    n_rev = row.shape[0]
    n_out = 0
    for i in range(seq.shape[0]):
        s, t, g = seq[i], ticks[i], gap[i]
        have = s - 1 == c[C_S1] and c[C_S1] - 1 == c[C_S2]
        d1 = t - c[C_T1]
        ratio = 0.0
        if have:
            d0 = c[C_T1] - c[C_T2]
            ratio = d1 / d0 if d0 > 0 else np.inf
        if c[C_SYNC] == 0:  # not synchronised: both indicators must agree on the reference gap
            if g == 1 and have and d1 > 0 and ratio > threshold and np.isfinite(ratio):
                found = _classify(ratio, class_ratio) == ev_class[0]
                if found and need_count:  # gaps alike: the teeth since the previous gap tell
                    found = c[C_EV] >= 0 and s - c[C_EV] == ev_count[0]
                c[C_EV] = s
                if found:
                    c[C_SEQ0] = s
                    c[C_TRUST] = s
                    c[C_SYNC] = 1
                    _open(c, cx, row, 0, OK, 0, 0.0)
                    row[0] = t
                    c[C_NHAVE] = 1
        else:
            expected = c[C_S1] + 1
            if s > expected:  # teeth expected .. s-1 lost
                if c[C_CODE] == OK:
                    c[C_CODE], c[C_POS], cx[0] = LOST, s - expected, 0.0
                while s > c[C_SEQ0] + n_rev * (c[C_REV] + 1):  # closing tooth lost too
                    n_out = _emit(c, cx, row, -1, n_out, index, start, stop, code, pos, xr,
                                  n_have, marks)
                    _open(c, cx, row, c[C_REV] + 1, LOST, s - expected, 0.0)
            rel = s - c[C_SEQ0]
            r = rel // n_rev
            p = rel - r * n_rev
            f = _tooth_fault(p, g, have, ratio, d1, exp_ratio, event, wide, threshold, glitch_ratio)
            if f == OK and event[p] == 1 and have and c[C_S2] - 1 == c[C_S3] and c[C_T2] > c[C_T3]:
                # a gap one pitch too long (its ratio nearer that than its own) after a regular tooth:
                # the tooth after the gap gave no edge, the next one would be taken for it
                longer = exp_ratio[p] * (1.0 + exp_ratio[(p + 1) % n_rev])
                q = (c[C_T1] - c[C_T2]) / (c[C_T2] - c[C_T3]) / exp_ratio[(p - 1) % n_rev]
                if ratio * ratio > longer * exp_ratio[p] and 1.0 / REGULAR_BEFORE_GAP < q < REGULAR_BEFORE_GAP:
                    f = NO_TOOTH0
            slip = event[p] == 0 and g == 1 and have and d1 > 0 and ratio > threshold
            e = 0
            d = 0
            if slip:  # which gap it is: of the places of gaps of its size, the one nearest to where the
                # last count that closed a clean revolution puts it (a few edges missed or added since)
                k = _classify(ratio, class_ratio)
                best = n_rev + 1
                for q in range(n_rev):
                    if ev_class[q] == k:
                        dq = (s - q - c[C_TRUST]) % n_rev
                        dd = dq if dq < n_rev - dq else dq - n_rev
                        if abs(dd) < best:
                            best, e, d = abs(dd), q, dd
            # the tooth before the gap gave no edge: one edge short, and a gap one pitch too long (within
            # the tolerance of real wheels beside the gap); measured over the last two intervals, so
            # that a tooth before it that moves does not hide the missing pitch, it must be nearer
            # that than a gap of its own length with an edge missed elsewhere (a slip)
            beside = (slip and e == 0 and p == n_rev - 1 and c[C_CODE] == OK
                      and ratio / beside_ratio < GAP_TOLERANCE and ratio / beside_ratio > 1.0 / GAP_TOLERANCE)
            if beside and c[C_S2] - 1 == c[C_S3] and c[C_T2] > c[C_T3]:
                span = (t - c[C_T2]) / (c[C_T2] - c[C_T3])
                beside = span * span > (beside_ratio + 1.0) * (exp_ratio[0] + 1.0)
            if slip and not beside:
                if abs(d) > max_shift:  # too far to be a few edges missed or added: the next gap must agree
                    phase = (s - e) % n_rev
                    confirmed = c[C_FAR] >= 0 and c[C_FAR_PHASE] == phase
                    c[C_FAR], c[C_FAR_PHASE] = s, phase
                    if not confirmed:
                        slip = False  # a fault of this revolution; the count goes on
                if c[C_CODE] == OK:
                    c[C_CODE], c[C_POS], cx[0] = SLIP if slip else GAP_OFF, p, ratio
            if beside:
                # one edge short and a gap one pitch too long: the tooth before the gap gave
                # no edge (attenuated); keep the revolution without it
                c[C_BESIDE] += 1
                n_out = _emit(c, cx, row, t, n_out, index, start, stop, code, pos, xr, n_have, marks)
                new_rev = c[C_REV] + 1
                c[C_SEQ0] = s - n_rev * new_rev
                c[C_TRUST] = c[C_SEQ0]
                _open(c, cx, row, new_rev, OK, 0, 0.0)
                row[0] = t
                c[C_NHAVE] = 1
            elif slip:  # a gap where the count says none: the wheel count slipped
                c[C_SLIPS] += 1
                c[C_FAR] = -1
                seq0 = c[C_TRUST] + d
                if abs(d) > max_shift:
                    c[C_TRUST] = seq0  # seen twice: the count moves there
                a2 = s - seq0  # the gap's place in the new count
                new_rev = a2 // n_rev
                c[C_SEQ0] = seq0
                if new_rev > c[C_REV]:  # gap came early: close the short revolution
                    n_out = _emit(c, cx, row, t if e == 0 and new_rev == c[C_REV] + 1 else -1, n_out, index, start,
                                  stop, code, pos, xr, n_have, marks)
                    while new_rev > c[C_REV] + 1:  # revolutions the count missed (seen-twice resync)
                        _open(c, cx, row, c[C_REV] + 1, SLIP, 0, ratio)
                        n_out = _emit(c, cx, row, -1, n_out, index, start, stop, code, pos, xr, n_have, marks)
                    _open(c, cx, row, new_rev, OK if e == 0 else SLIP, e, ratio if e else 0.0)
                    row[e] = t
                    c[C_NHAVE] = 1
                elif new_rev == c[C_REV] and e == 0:  # gap came late: drop the few teeth since the missed tooth 0
                    _open(c, cx, row, c[C_REV], OK, 0, 0.0)
                    row[0] = t
                    c[C_NHAVE] = 1
                else:  # another gap, or a gap of the revolution before: the open one (flagged) goes on
                    row[e] = t
                    c[C_NHAVE] += 1
            elif r == c[C_REV] + 1:  # p == 0: closes the open revolution, opens the next
                if f != OK and c[C_CODE] == OK:
                    c[C_CODE], c[C_POS], cx[0] = f, 0, ratio
                if c[C_CODE] == OK:
                    c[C_TRUST] = c[C_SEQ0]  # a clean revolution: its count is right
                n_out = _emit(c, cx, row, t, n_out, index, start, stop, code, pos, xr,
                              n_have, marks)
                _open(c, cx, row, r, f, 0, ratio)
                row[0] = t
                c[C_NHAVE] = 1
            else:
                if f != OK and c[C_CODE] == OK:
                    c[C_CODE], c[C_POS], cx[0] = f, p, ratio
                row[p] = t
                c[C_NHAVE] += 1
        c[C_S3], c[C_T3] = c[C_S2], c[C_T2]
        c[C_S2], c[C_T2] = c[C_S1], c[C_T1]
        c[C_S1], c[C_T1] = s, t
    return n_out


def teeth_reason(code: int, p: int, x: float, n_rev: int = 58, missing: int = 2,
                 wheel: Wheel | None = None) -> str:
    """Text of a revolution fault code (as in ``Revolutions.reasons``): what was seen and where,
    and what it can mean; what to change depends on the source (``process`` adds it:
    :func:`crankpress.process.offline.exclusion_advice`, docs/importing.md, "Real crank wheels").
    ``wheel``: the wheel when it is not the ``n_rev + missing`` - ``missing`` one."""
    w = wheel if wheel is not None else Wheel.missing_tooth(n_rev + missing, missing)
    wheel_name = w.name
    tables = w.sync_tables
    if code == LOST:
        return f"{p} teeth lost (sequence gap)"
    if code == FLAG:
        if tables.event[p % w.n_teeth]:
            return (f"no gap flag at tooth {p}, where the count expects the gap: an edge too many or missed in "
                    "this revolution (a split tooth beside the gap?) or the wheel is not " + wheel_name)
        return f"gap flag at tooth {p}, where the count expects no gap"
    if code == RATIO:
        if not tables.event[p % w.n_teeth]:
            return (f"interval ratio {x:.2f} at tooth {p} looks like the gap: an edge was missed before "
                    f"tooth {p} (a tooth too small to give one), or the wheel is not {wheel_name}")
        e = float(tables.ratio[p % w.n_teeth])
        return (f"interval ratio {x:.2f} at tooth {p} is not a gap (a {wheel_name} gap is "
                f"{e / GAP_TOLERANCE:.1f}-{e * GAP_TOLERANCE:.1f}): "
                "an edge too many in this revolution (noise, a double edge or a split tooth beside the gap), "
                "or the wheel is not " + wheel_name)
    if code == GLITCH:
        x = x / float(tables.ratio[p % w.n_teeth])  # the ratio relative to its expected value
        if tables.wide[p % w.n_teeth]:
            return (f"tooth glitch: interval into tooth {p} is {x:.2f}x its expected ratio, more than "
                    f"{GAP_TOLERANCE:.2f}x allowed beside the gap (a split or attenuated tooth there, or the "
                    f"wheel is not {wheel_name})")
        if x > 1.0:
            return (f"tooth glitch: interval into tooth {p} is {x:.2f}x its expected ratio (an edge missed "
                    "before it, or a displaced edge)")
        return (f"tooth glitch: interval into tooth {p} is {x:.2f}x its expected ratio (an extra edge: noise or "
                "a double edge; or a displaced edge)")
    if code == NONINC:
        return f"non-increasing tooth times at tooth {p}"
    if code == SLIP:
        return (f"gap found at tooth {p} (flag and ratio {x:.2f} agree): tooth count slipped, resynchronised "
                f"({'an edge too many' if p < n_rev // 2 else 'an edge missed'} in this revolution, or the "
                f"wheel is not {wheel_name})")
    if code == NO_TOOTH0:
        return (f"gap into tooth {p} one pitch too long (ratio {x:.2f}) after a regular tooth: tooth {p} gave no "
                "edge (the next tooth would be taken for it, every later tooth a pitch off), or the wheel is not "
                f"{wheel_name}")
    if code == GAP_OFF:
        return (f"gap found at tooth {p} (flag and ratio {x:.2f} agree), too far from any place of a gap for a few "
                f"edges missed or added: an edge missed before tooth {p} (its doubled interval looks like a gap), "
                f"or the wheel is not {wheel_name}; the count goes on (it moves there only if the next gap agrees)")
    return ""


def _check_block(state: TeethState, block: ToothBlock) -> TeethState:
    if block.pattern or state.wheel is not None:
        have_w, want_w = block.wheel, state.crank_wheel
        if have_w != want_w and (block.pattern or block.teeth):
            raise ToothStreamError(f"tooth block of wheel {block.channel!r} is a {have_w.name} wheel, "
                                   f"the stage expects {want_w.name}")
        return _check_timer(state, block)
    for name, have, want in (("teeth", block.teeth, state.teeth), ("missing", block.missing, state.missing)):
        if have and have != want:
            raise ToothStreamError(f"tooth block of wheel {block.channel!r} says {name}={have}, "
                                   f"the stage expects {want}")
    return _check_timer(state, block)


def _check_timer(state: TeethState, block: ToothBlock) -> TeethState:
    if state.timer_hz is not None and (block.timer_hz != state.timer_hz or block.bits != state.bits):
        raise ToothStreamError(
            f"tooth block timer {block.timer_hz:g} Hz / {block.bits} bits, stream uses "
            f"{state.timer_hz:g} Hz / {state.bits} bits")
    if state.next_tooth >= 0 and block.first_tooth < state.next_tooth:
        raise ToothStreamError(
            f"tooth block starts at tooth {block.first_tooth}, before the expected {state.next_tooth} "
            "(blocks overlap or are out of order)")
    if block.gap.shape != block.ticks.shape:
        raise ToothStreamError(f"gap flags have shape {block.gap.shape}, ticks {block.ticks.shape}")
    return state


def teeth_step(state: TeethState, block: ToothBlock) -> tuple[TeethState, Revolutions]:
    """Add one tooth block; return the revolutions it completes.

    Parameters
    ----------
    state : TeethState
        From :func:`teeth_init` or the previous call.
    block : ToothBlock
        The next teeth of the stream (sequence numbers may jump forward: lost teeth).

    Returns
    -------
    state : TeethState
    revolutions : Revolutions
        ``index`` counts revolutions from the first synchronised one (0); for a valid
        revolution ``mark_ticks[i, p]`` is tooth ``p``'s time, int64 ticks since the
        stream's first tooth; flagged rows hold -1 and a reason in ``reasons``.
        ``start_ticks`` / ``end_ticks`` are its tooth 0 and the next one (-1 if lost).

    Examples
    --------
    The tooth blocks of five revolutions at 1000 rpm (simulated ECU, decoded CAN frames);
    the first revolution before the gap and the last, unfinished one are not put out:

    >>> from crankpress.acquire.can_stream import ToothStreamDecoder
    >>> from crankpress.acquire.sim.ecu import SimEcu, ToothWheelConfig, constant_speed_tooth_times
    >>> frames = SimEcu(*constant_speed_tooth_times(1000.0, 5, ToothWheelConfig())).frames()
    >>> dec = ToothStreamDecoder()
    >>> blocks = [b for msg in frames for b in dec.feed_message(msg)] + dec.finish()
    >>> tooth_blocks = [b for b in blocks if isinstance(b, ToothBlock)]
    >>> st = teeth_init()
    >>> for blk in tooth_blocks:
    ...     st, revs = teeth_step(st, blk)
    ...     print(revs.index, revs.valid, revs.n_marks)
    [0 1] [ True  True] [58 58]
    [2] [ True] [58]
    """
    state = _check_block(state, block)
    n = len(block)
    n_rev = state.row.shape[0]
    raw = np.ascontiguousarray(block.ticks)
    origin = state.origin_raw if state.origin_raw is not None else (int(raw[0]) if n else None)
    ticks = np.empty(n, np.int64)
    last_raw, last_ticks = state.last_raw, state.last_ticks
    if n:
        prev_raw = last_raw if state.origin_raw is not None else origin
        assert prev_raw is not None  # origin is the first tick when there was none
        last_raw, last_ticks = _unwrap(raw, np.int64(prev_raw), np.int64(last_ticks),
                                       np.int64(1) << block.bits, ticks)
    seq = block.first_tooth + np.arange(n, dtype=np.int64)
    expected = state.next_tooth if state.next_tooth >= 0 else block.first_tooth
    cap = max((block.first_tooth + n - expected) // n_rev + 3, 3)
    c, cx, row = state.carry.copy(), np.array([state.carry_x]), state.row.copy()
    index, start, stop = np.empty(cap, np.int64), np.empty(cap, np.int64), np.empty(cap, np.int64)
    code, pos, n_have = np.empty(cap, np.int64), np.empty(cap, np.int64), np.empty(cap, np.int64)
    xr = np.empty(cap)
    marks = np.full((cap, n_rev), -1, np.int64)
    wheel = state.crank_wheel
    tb = wheel.sync_tables
    m = _sync_wheel(seq, ticks, np.ascontiguousarray(block.gap, dtype=np.uint8), tb.ratio, tb.event, tb.wide,
                    tb.event_class, tb.event_count, tb.class_ratio, tb.need_count, tb.threshold, tb.beside_ratio,
                    GLITCH_RATIO, resync_shift(wheel), c, cx, row, index, start, stop, code, pos, xr, n_have, marks)
    reasons = tuple((int(index[i]), teeth_reason(int(code[i]), int(pos[i]), float(xr[i]), n_rev,
                                                 state.missing, wheel))
                    for i in range(m) if code[i] != OK)
    out = Revolutions(index=index[:m], start_ticks=start[:m], end_ticks=stop[:m],
                      mark_ticks=marks[:m], valid=code[:m] == OK, n_marks=n_have[:m],
                      reasons=reasons)
    new = evolve(state, timer_hz=float(block.timer_hz), bits=int(block.bits), origin_raw=origin,
                 last_raw=int(last_raw), last_ticks=int(last_ticks),
                 next_tooth=int(block.first_tooth + n) if n else state.next_tooth,
                 carry=c, carry_x=float(cx[0]), row=row)
    return new, out


def tooth_kinematics_init(calibration: ToothCalibration | None = None, *, teeth: int = 60, missing: int = 2,
                          step_deg: float | None = None, timer_hz: float,
                          skip_beside_gap: bool = False, wheel: Wheel | None = None) -> KinematicsState:
    """Kinematics stage state for tooth revolutions (the encoder path's stage, reused).

    Parameters
    ----------
    calibration : ToothCalibration, optional
        Learned tooth angles (:mod:`crankpress.process.tooth_calibration`); None = the
        wheel's nominal tooth angles.
    wheel : Wheel, optional
        The wheel; default the ``teeth - missing`` one.
    step_deg : float, optional
        Uniform grid step; default the nominal pitch (6 deg on a 60-2 wheel, 60 samples
        per revolution, so the 18th-order filter has its cut-off at 0.6 x Nyquist), halved
        until the grid has more than 36 samples per revolution (5 deg on a 36-1 wheel).
    timer_hz : float
        The tooth timer's frequency (``ToothBlock.timer_hz``).
    skip_beside_gap : bool
        Leave out the last tooth before the gap as a node: on wheels whose tooth beside the
        gap is attenuated or moves from revolution to revolution (gap ratios that vary) its
        edge time says little about the crank angle; the cubic then bridges one pitch more.

    Notes
    -----
    Feed the :class:`Revolutions` of :func:`teeth_step` to
    :func:`crankpress.process.kinematics.kinematics_step`: each tooth is a node at
    ``360 r + tooth_deg[p]`` (wheel frame: 0 = the mean-tooth position of tooth 0 of
    revolution 0), a local cubic through the nodes gives the time at every grid angle -
    across the gap too, where the two grid points inside it are interpolated from the
    teeth on both sides - then central differences and the zero-phase order filter.
    """
    w = wheel if wheel is not None else Wheel.missing_tooth(teeth, missing)
    pitch = w.pitch_deg
    step = pitch if step_deg is None else float(step_deg)
    while step_deg is None and 360.0 / step <= 2 * ORDER_FILTER_CUTOFF_ORDER:  # e.g. 36-1: 5 deg, not 10
        step /= 2.0
    if calibration is None:
        tooth_deg = w.tooth_deg
    else:
        tooth_deg = np.asarray(calibration.tooth_deg, dtype=np.float64)
        if tooth_deg.shape != (w.n_teeth,):
            raise ValueError(f"calibration has {tooth_deg.shape[0]} teeth, the wheel {w.n_teeth}")
    table = EncoderCalibration(mark_deg=tooth_deg, source="tooth angles")
    state = kinematics_init(table, ppr=w.n_teeth, step_deg=step, timebase_hz=timer_hz)
    if skip_beside_gap:
        mark_deg = state.mark_deg.copy()
        mark_deg[-1] = np.nan  # runs() drops nodes without an angle
        state = evolve(state, mark_deg=mark_deg)
    return state
