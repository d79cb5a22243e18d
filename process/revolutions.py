"""Revolution indexing: which degree mark is which, counted from the 1-ppr edge.

Every revolution (from one 1-ppr edge to the next) must hold exactly ``ppr`` fine-track
edges, with no interval far off its neighbours: every interval between two of its marks,
the first against the previous revolution's last mark and the last against the next
revolution's mark 0, so that an edge displaced at either end of a revolution (marks 0 and
``ppr - 1``) is caught as one in its middle is. Mark 0 is the first fine edge after the
1-ppr edge, or the one just before it when that lies within :data:`INDEX_MARK_FRACTION`
of the local pitch: an index that coincides with a degree mark (a Z pulse aligned to A)
then keeps its mark 0 whichever way timing jitter orders the two edges. A revolution that does not is flagged
with the reason and excluded from everything downstream; it is never repaired.

The marks before the first index are revolution -1, counted back from it (the last of
them is mark ``ppr - 1``), and the marks after the last index a last partial revolution
counted on from it (:func:`revolutions_flush`), each checked as a whole revolution is, so a
short capture keeps every angle it holds.

Stage contract: ``revolutions_step(state, edges) -> (state, Revolutions)``, pure; feed it
the :class:`~crankpress.process.edges.EdgeTimes` of both trains in any interleaving.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field

import numba
import numpy as np

from .edges import EdgeTimes
from .state import evolve

#: An interval further than this factor from the mean of its two neighbours is a glitch
#: (an edge displaced by more than 0.29 of a mark pitch: (1 + d) / (1 - d / 2) = 1.5).
GLITCH_RATIO = 1.5
#: A fine edge this fraction of the local pitch (or less) before the 1-ppr edge is mark 0
#: of the revolution the 1-ppr edge starts (the index coincides with that mark).
INDEX_MARK_FRACTION = 0.25
#: Fewest marks of a partial revolution (before the first index, after the last) that are used.
MIN_PARTIAL_MARKS = 4


@dataclass(frozen=True)
class Revolutions:
    """Revolutions completed by one step.

    ``index[i]`` counts revolutions from the trigger (0 = the first). ``start_ticks`` /
    ``end_ticks`` are the 1-ppr edges around it; for a valid revolution
    ``mark_ticks[i, k]`` is the edge time of mark ``k`` (int64 ticks since the trigger).
    Rows of flagged revolutions hold -1 in ``mark_ticks`` and a reason in ``reasons``.
    """

    index: np.ndarray
    start_ticks: np.ndarray
    end_ticks: np.ndarray
    mark_ticks: np.ndarray
    valid: np.ndarray
    n_marks: np.ndarray
    reasons: tuple = ()

    def __len__(self) -> int:
        return int(self.index.shape[0])

    def reasons_for(self, index: int) -> str:
        """Why revolution ``index`` was flagged ('' if it was not)."""
        return dict(self.reasons).get(index, "")

    def runs(self, mark_deg: np.ndarray,
             timebase_hz: float) -> Iterator[tuple[int, int, np.ndarray | None, np.ndarray | None]]:
        """The runs of consecutive valid revolutions, and each flagged one alone, in order.

        Yields ``(first, last, theta_deg, t_s)``: the indices of the run's first and last
        revolution and, for every mark of the run, its angle (``360 r + mark_deg[k]``, deg)
        and time (s); a flagged revolution ``r`` yields ``(r, r, None, None)``. The
        processing stages take a run in one go: one node array per run, not per revolution.
        """
        index, valid = self.index, self.valid
        n = len(self)
        i = 0
        while i < n:
            r = int(index[i])
            if not valid[i]:
                yield r, r, None, None
                i += 1
                continue
            j = i + 1
            while j < n and valid[j] and index[j] == index[j - 1] + 1:
                j += 1
            theta = (360.0 * index[i:j, None] + mark_deg[None, :]).ravel()
            ticks = self.mark_ticks[i:j].ravel()
            t = ticks / timebase_hz
            # marks not seen (-1: a tooth wheel's tooth beside the gap) or not used (NaN angle)
            use = (ticks >= 0) & np.isfinite(theta)
            if not use.all():
                theta, t = theta[use], t[use]
            yield r, int(index[j - 1]), theta, t
            i = j


@dataclass(frozen=True)
class RevolutionState:
    """Edges not yet assigned to a finished revolution."""

    ppr: int = 360
    rev_ticks: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    deg_ticks: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    next_index: int = 0
    rev_channel: str = "rev"
    deg_channel: str = "deg"
    #: The last fine edge of the last revolution cut (0 or 1 of them): the left neighbour of the next
    #: revolution's first interval, whichever step its edges arrive in.
    last_mark_ticks: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))


@numba.njit(cache=True, nogil=True)
def _mark_zero(deg, lo, s, fraction):
    """Index in ``deg`` (searched from ``lo``) of mark 0 for the 1-ppr edge at ``s``: the first
    fine edge at or after ``s``, or the previous one if it lies within ``fraction`` of the
    pitch between the two before ``s``."""
    j = lo + np.searchsorted(deg[lo:], s)
    if lo < j < deg.shape[0] and s - deg[j - 1] <= fraction * (deg[j] - deg[j - 1]):
        return j - 1
    return j


@numba.njit(cache=True, nogil=True)
def _index_revolutions(rev, deg, ppr, glitch_ratio, fraction, start, end, n_marks, code, glitch_k, glitch_x,
                       mark_ticks, prev_tick, has_prev):
    """Cut ``deg`` edges into the revolutions between consecutive ``rev`` edges.

    Fills row ``i`` of the outputs for every revolution whose end edge is followed by a
    fine edge (as the oracle in tests/helpers/oracles_process.py); mark 0 of each revolution by
    :func:`_mark_zero`: ``code`` 0 valid, 1 wrong count, 2 non-increasing, 3 glitch
    (``glitch_k`` the mark, ``glitch_x`` its ratio). ``prev_tick`` (when ``has_prev``): the
    fine edge before ``deg[0]``, the left neighbour of the first revolution's first interval.
    Returns (revolutions, rev edges consumed, deg edges consumed).
    """
    n_rev, n_deg = rev.shape[0], deg.shape[0]
    ir, idg, n = 0, 0, 0
    while n_rev - ir >= 2 and n_deg - idg > 0 and deg[n_deg - 1] >= rev[ir + 1]:
        s, e = rev[ir], rev[ir + 1]
        lo = _mark_zero(deg, idg, s, fraction)
        hi = max(lo, _mark_zero(deg, lo, e, fraction))
        m = hi - lo
        start[n], end[n], n_marks[n], code[n] = s, e, m, 0
        if m != ppr:
            code[n] = 1
        else:
            ok = True
            for k in range(lo + 1, hi):
                if deg[k] - deg[k - 1] <= 0:
                    ok = False
                    break
            if not ok:
                code[n] = 2
            else:
                before = deg[lo - 1] if lo > 0 else prev_tick  # the previous revolution's last mark
                k0 = 0 if (lo > 0 or has_prev) and deg[lo] > before else 1
                for k in range(k0, m - 1):  # interval k = marks[k] -> marks[k + 1]; marks[m] = the next mark 0
                    iv = deg[lo + k + 1] - deg[lo + k]
                    left = deg[lo + k] - (deg[lo + k - 1] if k > 0 else before)
                    nb = left + (deg[lo + k + 2] - deg[lo + k + 1])
                    x = iv / (0.5 * nb)
                    if x > glitch_ratio or x < 1.0 / glitch_ratio:
                        code[n], glitch_k[n], glitch_x[n] = 3, k, x
                        break
            if code[n] == 0:
                for k in range(m):
                    mark_ticks[n, k] = deg[lo + k]
        ir += 1
        idg = hi
        n += 1
    return n, ir, idg


def _reason(code: int, n_marks: int, ppr: int, k: int, x: float) -> str:
    if code == 1:
        return f"{n_marks} marks instead of {ppr}"
    if code == 2:
        return "non-increasing edge times"
    if code == 3:
        return f"counter glitch: interval mark {k}->{k + 1} is {x:.2f}x its neighbours"
    return ""


def pending_edges(state: RevolutionState, edges: EdgeTimes) -> tuple[np.ndarray, np.ndarray]:
    """The state's unconsumed 1-ppr and fine-track edge times with ``edges`` appended to
    their train (int64 ticks)."""
    rev, deg = state.rev_ticks, state.deg_ticks
    if edges.channel == state.rev_channel:
        rev = np.concatenate((rev, edges.ticks))
    elif edges.channel == state.deg_channel:
        deg = np.concatenate((deg, edges.ticks))
    else:
        raise ValueError(f"unexpected pulse train {edges.channel!r} "
                         f"(want {state.rev_channel!r} or {state.deg_channel!r})")
    return rev, deg


def revolutions_step(state: RevolutionState, edges: EdgeTimes) -> tuple[RevolutionState, Revolutions]:
    """Add edges of either train; return the revolutions that are now complete."""
    rev, deg = pending_edges(state, edges)
    ppr = state.ppr
    if rev.shape[0] < 2 or deg.shape[0] == 0 or deg[-1] < rev[1]:  # no revolution complete yet
        empty = np.zeros(0, np.int64)
        out = Revolutions(index=empty, start_ticks=empty, end_ticks=empty,
                          mark_ticks=np.zeros((0, ppr), np.int64), valid=np.zeros(0, bool), n_marks=empty)
        return evolve(state, rev_ticks=rev, deg_ticks=deg), out
    cap = max(rev.shape[0] - 1, 0)
    rev = np.ascontiguousarray(rev, dtype=np.int64)
    deg = np.ascontiguousarray(deg, dtype=np.int64)
    start, end, n_marks = np.empty(cap, np.int64), np.empty(cap, np.int64), np.empty(cap, np.int64)
    code, glitch_k, glitch_x = np.empty(cap, np.int64), np.zeros(cap, np.int64), np.zeros(cap)
    mark_ticks = np.full((cap, ppr), -1, dtype=np.int64)
    last = state.last_mark_ticks
    n, used_rev, used_deg = _index_revolutions(rev, deg, ppr, GLITCH_RATIO, INDEX_MARK_FRACTION, start, end,
                                               n_marks, code, glitch_k, glitch_x, mark_ticks,
                                               int(last[0]) if last.shape[0] else 0, bool(last.shape[0]))
    index = np.arange(state.next_index, state.next_index + n, dtype=np.int64)
    code = code[:n]
    reasons = tuple((int(index[i]), _reason(int(code[i]), int(n_marks[i]), ppr, int(glitch_k[i]), float(glitch_x[i])))
                    for i in np.nonzero(code)[0])
    out = Revolutions(index=index, start_ticks=start[:n], end_ticks=end[:n], mark_ticks=mark_ticks[:n],
                      valid=code == 0, n_marks=n_marks[:n], reasons=reasons)
    if state.next_index == 0 and n:  # the marks before the first index, counted back from it
        lead = deg[:_mark_zero(deg, 0, rev[0], INDEX_MARK_FRACTION)]
        if lead.shape[0] >= MIN_PARTIAL_MARKS:
            out = _join(_partial(lead, ppr, -1, int(lead[0]), int(rev[0]), ppr - lead.shape[0]), out)
    new = evolve(state, rev_ticks=rev[used_rev:].copy(), deg_ticks=deg[used_deg:].copy(),
                 next_index=state.next_index + n,
                 last_mark_ticks=deg[used_deg - 1:used_deg].copy() if used_deg else state.last_mark_ticks)
    return new, out


def revolutions_flush(state: RevolutionState) -> tuple[RevolutionState, Revolutions]:
    """End of record: the marks after the last index, counted on from it, as a last partial
    revolution (none when fewer than :data:`MIN_PARTIAL_MARKS` or no index was seen)."""
    rev, deg = state.rev_ticks, state.deg_ticks
    none = _partial(np.zeros(0, np.int64), state.ppr, state.next_index, 0, 0, 0)
    if rev.shape[0] == 0 or state.next_index == 0 and rev.shape[0] < 2:
        return state, none  # no revolution at all: nothing to count from
    lo = _mark_zero(deg, 0, rev[0], INDEX_MARK_FRACTION)
    hi = int(np.searchsorted(deg, rev[1])) if rev.shape[0] > 1 else deg.shape[0]
    tail = deg[lo:hi]
    if tail.shape[0] < MIN_PARTIAL_MARKS:
        return state, none
    # bounded by a next index (no fine edge after it, so not cut yet): a whole revolution may be there
    out = _partial(tail, state.ppr, state.next_index, int(rev[0]), int(rev[1]) if rev.shape[0] > 1 else int(tail[-1]),
                   0, whole=rev.shape[0] > 1)
    return evolve(state, rev_ticks=rev[1:].copy(), deg_ticks=deg[hi:].copy(), next_index=state.next_index + 1), out


def _partial(marks: np.ndarray, ppr: int, index: int, start: int, end: int, k0: int, *,
             whole: bool = False) -> Revolutions:
    """Revolution ``index`` holding only marks ``k0 .. k0 + len(marks) - 1`` (the others -1),
    checked as a whole one is (count below ``ppr``, or up to it when ``whole``, increasing, no
    glitch); empty without marks."""
    m = marks.shape[0]
    if m == 0:
        empty = np.zeros(0, np.int64)
        return Revolutions(index=empty, start_ticks=empty, end_ticks=empty, mark_ticks=np.zeros((0, ppr), np.int64),
                           valid=np.zeros(0, bool), n_marks=empty)
    iv = np.diff(marks)
    reason = ""
    if m > ppr or m == ppr and not whole:
        reason = f"{m} marks beyond the first or last index, a revolution holds {ppr}"
    elif (iv <= 0).any():
        reason = _reason(2, m, ppr, 0, 0.0)
    else:
        x = iv[1:m - 2] / (0.5 * (iv[0:m - 3] + iv[2:m - 1]))
        bad = np.flatnonzero((x > GLITCH_RATIO) | (x < 1.0 / GLITCH_RATIO))
        if bad.size:
            reason = _reason(3, m, ppr, k0 + int(bad[0]) + 1, float(x[bad[0]]))
    row = np.full((1, ppr), -1, np.int64)
    if not reason:
        row[0, k0:k0 + m] = marks
    return Revolutions(index=np.array([index], np.int64), start_ticks=np.array([start], np.int64),
                       end_ticks=np.array([end], np.int64), mark_ticks=row, valid=np.array([not reason]),
                       n_marks=np.array([m], np.int64), reasons=((index, reason),) if reason else ())


def _join(a: Revolutions, b: Revolutions) -> Revolutions:
    """``a`` then ``b`` as one :class:`Revolutions`."""
    return Revolutions(index=np.concatenate([a.index, b.index]), start_ticks=np.concatenate([a.start_ticks,
                       b.start_ticks]), end_ticks=np.concatenate([a.end_ticks, b.end_ticks]),
                       mark_ticks=np.concatenate([a.mark_ticks, b.mark_ticks]), valid=np.concatenate([a.valid,
                       b.valid]), n_marks=np.concatenate([a.n_marks, b.n_marks]), reasons=a.reasons + b.reasons)
