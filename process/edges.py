"""Counter values -> edge times: wrap-safe unwrapping of both encoder trains.

Both pulse trains are latched by counters on one 80 MHz timebase. Tick 0 is the start
trigger, which is also sample 0 of the ADC: the raw counter value at the trigger comes
from the recording's metadata (:class:`CounterOrigin`), else it is the first 1-ppr edge.
Edge times are kept as int64 ticks since the trigger (negative for edges latched before
it), so nothing is lost to floating point however long the recording; divide by the
timebase for seconds.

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
class CounterOrigin:
    """Where the counter trains lie relative to the start trigger (t = 0 of the ADC).

    Attributes
    ----------
    trigger_raw : int or None
        Raw free-running counter value at the trigger (edge-timestamp trains); None = the
        first edge of the 1-ppr train is the trigger.
    first_edge_ticks : tuple of (str, int)
        Per period train: ticks from the trigger to the edge that opens its first period
        (default 0: the period counter was armed by the trigger).
    """

    trigger_raw: int | None = None
    first_edge_ticks: tuple = ()


def counter_origin_from_metadata(metadata: dict) -> CounterOrigin:
    """The :class:`CounterOrigin` of a recording: ``sensors.counters.trigger_ticks`` (importers)
    or ``start_ticks`` (simulator), and ``sensors.counters.<train>.first_edge_ticks``."""
    c = metadata.get("sensors", {}).get("counters", {}) if isinstance(metadata, dict) else {}
    if not isinstance(c, dict):
        return CounterOrigin()
    raw = c.get("trigger_ticks", c.get("start_ticks"))
    first = tuple(sorted((str(k), int(v["first_edge_ticks"])) for k, v in c.items()
                         if isinstance(v, dict) and isinstance(v.get("first_edge_ticks"), int)))
    return CounterOrigin(int(raw) if isinstance(raw, int) and not isinstance(raw, bool) else None, first)


@dataclass(frozen=True)
class EdgeState:
    """Per-channel unwrapping state (``None`` until the first block of the train)."""

    origin_raw: int | None = None  # raw latched value of the trigger edge
    last_raw: dict | None = None  # channel -> raw value of its previous edge
    last_abs: dict | None = None  # channel -> int64 ticks of its previous edge
    next_edge: dict | None = None  # channel -> expected sequence number of the next edge
    first_edge_ticks: tuple = ()  # (channel, ticks) of period trains, see CounterOrigin


def edges_init(origin: CounterOrigin | None = None) -> EdgeState:
    """Fresh unwrapping state for the trains placed by ``origin`` (None: first 1-ppr edge = trigger)."""
    o = origin or CounterOrigin()
    return EdgeState(origin_raw=o.trigger_raw, first_edge_ticks=tuple(o.first_edge_ticks))


@numba.njit(cache=True, nogil=True)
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

    Edge timestamps count from the state's ``origin_raw`` (else the first edge of
    ``trigger_channel`` is tick 0); the first value of each train is placed by the signed
    difference modulo ``2**bits`` (valid within half the counter range), so a train may
    start before the trigger. Period blocks are cumulated from the train's
    ``first_edge_ticks`` (default 0, the trigger). Raises :class:`CounterGapError` when a block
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
                    f"counter train {ch!r} delivered edges before the trigger train {trigger_channel!r} "
                    "and the recording does not say the counter value at the trigger "
                    "(metadata sensors.counters.trigger_ticks)"
                )
            origin = int(raw[0])
        if ch in last_raw:
            prev_raw, prev_abs = last_raw[ch], last_abs[ch]
        elif raw.shape[0]:
            modulus = 1 << block.bits
            d0 = (int(raw[0]) - origin) % modulus
            prev_raw, prev_abs = int(raw[0]), d0 - modulus if d0 >= modulus // 2 else d0
        else:
            prev_raw, prev_abs = origin, 0
        pr, pa = _unwrap(raw, np.int64(prev_raw), np.int64(prev_abs), np.int64(1) << block.bits, out)
    elif block.kind == CounterKind.PERIOD:
        acc = last_abs.get(ch, dict(state.first_edge_ticks).get(ch, 0))
        np.cumsum(raw.astype(np.int64), out=out)
        out += acc
        pr, pa = 0, int(out[-1]) if out.size else acc
    else:
        raise ValueError(f"counter train {ch!r}: unknown counter kind {block.kind!r}")
    last_raw[ch], last_abs[ch] = int(pr), int(pa)
    next_edge[ch] = expected + raw.shape[0]
    new = evolve(state, origin_raw=origin, last_raw=last_raw, last_abs=last_abs, next_edge=next_edge)
    return new, EdgeTimes(ch, block.first_edge, out, block.timebase_hz)
