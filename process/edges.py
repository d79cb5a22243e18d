"""Counter values -> edge times: wrap-safe unwrapping of both encoder trains.

Both pulse trains are latched by counters on one 80 MHz timebase, started by the same
trigger (the first 1-ppr edge). Edge times are kept as int64 ticks since the trigger, so
nothing is lost to floating point however long the recording; divide by the timebase
for seconds.

Stage contract: ``edges_step(state, block) -> (state, EdgeTimes)``, pure.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from ..recording.blocks import CounterBlock, CounterKind
from .state import evolve


class CounterGapError(ValueError):
    """Counter blocks of one train do not follow each other (lost block)."""


@dataclass(frozen=True)
class EdgeTimes:
    """Consecutive edges of one pulse train, int64 ticks since the start trigger."""

    channel: str
    first_edge: int
    ticks: np.ndarray  # int64 (n,)
    timebase_hz: float

    def seconds(self) -> np.ndarray:
        """Edge times in seconds since the trigger."""
        return self.ticks / self.timebase_hz


@dataclass(frozen=True)
class EdgeState:
    """Per-channel unwrapping state (``None`` until the first block of the train)."""

    origin_raw: int | None = None  # raw latched value of the trigger edge
    last_raw: dict | None = None  # channel -> raw value of its previous edge
    last_abs: dict | None = None  # channel -> int64 ticks of its previous edge
    next_edge: dict | None = None  # channel -> expected sequence number of the next edge


@numba.njit(cache=True)
def _unwrap(raw, last_raw, last_abs, modulus, out):
    """``out[i] = out[i-1] + (raw[i] - raw[i-1]) mod modulus`` continuing from (last_raw, last_abs)."""
    prev_raw, acc = last_raw, last_abs
    for i in range(raw.shape[0]):
        r = np.int64(raw[i])
        acc += (r - prev_raw) % modulus
        out[i] = acc
        prev_raw = r
    return prev_raw, acc


def edges_step(state: EdgeState, block: CounterBlock, trigger_channel: str = "rev") -> tuple[EdgeState, EdgeTimes]:
    """Unwrap one counter block into int64 edge ticks since the trigger.

    The first edge of ``trigger_channel`` defines tick 0 for edge timestamps; period
    blocks are cumulated from the trigger. Raises :class:`CounterGapError` when a block
    does not continue its train (the recording lost data).
    """
    last_raw = dict(state.last_raw or {})
    last_abs = dict(state.last_abs or {})
    next_edge = dict(state.next_edge or {})
    ch = block.channel
    expected = next_edge.get(ch, 0)
    if block.first_edge != expected:
        raise CounterGapError(
            f"counter train {ch!r}: block starts at edge {block.first_edge}, expected {expected} "
            f"(at {block.time_s:.6f} s): {block.first_edge - expected} edges lost"
        )
    raw = np.ascontiguousarray(block.ticks)
    out = np.empty(raw.shape[0], dtype=np.int64)
    origin = state.origin_raw
    if block.kind == CounterKind.EDGE_TIMESTAMP:
        if origin is None:
            if ch != trigger_channel:
                raise CounterGapError(
                    f"counter train {ch!r} delivered edges before the trigger train {trigger_channel!r}"
                )
            origin = int(raw[0])
        prev_raw = last_raw.get(ch, origin)
        prev_abs = last_abs.get(ch, 0)
        pr, pa = _unwrap(raw, np.int64(prev_raw), np.int64(prev_abs), np.int64(1) << block.bits, out)
    elif block.kind == CounterKind.PERIOD:
        acc = last_abs.get(ch, 0)
        np.cumsum(raw.astype(np.int64), out=out)
        out += acc
        pr, pa = 0, int(out[-1]) if out.size else acc
    else:
        raise ValueError(f"counter train {ch!r}: unknown counter kind {block.kind!r}")
    last_raw[ch], last_abs[ch] = int(pr), int(pa)
    next_edge[ch] = expected + raw.shape[0]
    new = evolve(state, origin_raw=origin, last_raw=last_raw, last_abs=last_abs, next_edge=next_edge)
    return new, EdgeTimes(ch, block.first_edge, out, block.timebase_hz)
