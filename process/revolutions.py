"""Revolution indexing: which degree mark is which, counted from the 1-ppr edge.

Every revolution (from one 1-ppr edge to the next) must hold exactly ``ppr`` fine-track
edges, with no interval far off its neighbours. A revolution that does not is flagged
with the reason and excluded from everything downstream; it is never repaired.

Stage contract: ``revolutions_step(state, edges) -> (state, Revolutions)``, pure; feed it
the :class:`~crankpress.process.edges.EdgeTimes` of both trains in any interleaving.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .state import evolve
from .edges import EdgeTimes

#: An interval further than this factor from the mean of its two neighbours is a glitch
#: (an edge displaced by more than about a quarter of a mark pitch).
GLITCH_RATIO = 1.5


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


@dataclass(frozen=True)
class RevolutionState:
    """Edges not yet assigned to a finished revolution."""

    ppr: int = 360
    rev_ticks: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    deg_ticks: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    next_index: int = 0
    rev_channel: str = "rev"
    deg_channel: str = "deg"


def _check(marks: np.ndarray, start: int, end: int, ppr: int) -> str:
    """Reason a revolution's marks are unusable, or '' if they are fine."""
    if marks.shape[0] != ppr:
        return f"{marks.shape[0]} marks instead of {ppr}"
    intervals = np.diff(marks)
    if np.any(intervals <= 0) or marks[0] < start or marks[-1] >= end:
        return "non-increasing edge times"
    ratio = intervals[1:-1] / (0.5 * (intervals[:-2] + intervals[2:]))
    bad = np.nonzero((ratio > GLITCH_RATIO) | (ratio < 1.0 / GLITCH_RATIO))[0]
    if bad.size:
        k = int(bad[0]) + 1
        return f"counter glitch: interval mark {k}->{k + 1} is {ratio[k - 1]:.2f}x its neighbours"
    return ""


def revolutions_step(state: RevolutionState, edges: EdgeTimes) -> tuple[RevolutionState, Revolutions]:
    """Add edges of either train; return the revolutions that are now complete."""
    rev, deg = state.rev_ticks, state.deg_ticks
    if edges.channel == state.rev_channel:
        rev = np.concatenate((rev, edges.ticks))
    elif edges.channel == state.deg_channel:
        deg = np.concatenate((deg, edges.ticks))
    else:
        raise ValueError(f"unexpected pulse train {edges.channel!r} (want {state.rev_channel!r} or {state.deg_channel!r})")
    ppr = state.ppr
    rows = []
    while rev.shape[0] >= 2 and deg.shape[0] and deg[-1] >= rev[1]:
        start, end = int(rev[0]), int(rev[1])
        lo, hi = np.searchsorted(deg, [start, end])
        marks = deg[lo:hi]
        reason = _check(marks, start, end, ppr)
        rows.append((start, end, marks if not reason else None, marks.shape[0], reason))
        rev, deg = rev[1:], deg[hi:]
    n = len(rows)
    mark_ticks = np.full((n, ppr), -1, dtype=np.int64)
    for i, row in enumerate(rows):
        if row[2] is not None:
            mark_ticks[i] = row[2]
    index = np.arange(state.next_index, state.next_index + n, dtype=np.int64)
    out = Revolutions(
        index=index,
        start_ticks=np.array([r[0] for r in rows], dtype=np.int64),
        end_ticks=np.array([r[1] for r in rows], dtype=np.int64),
        mark_ticks=mark_ticks,
        valid=np.array([not r[4] for r in rows], dtype=bool),
        n_marks=np.array([r[3] for r in rows], dtype=np.int64),
        reasons=tuple((int(index[i]), r[4]) for i, r in enumerate(rows) if r[4]),
    )
    new = evolve(state, rev_ticks=rev.copy(), deg_ticks=deg.copy(), next_index=state.next_index + n)
    return new, out
