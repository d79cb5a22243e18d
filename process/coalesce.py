"""Merge consecutive raw blocks into fewer, larger ones before processing (offline speed).

Every stage gives the same output however its input is split (the chunk-size invariance
the tests check), so offline processing may hand it a few seconds of data at a time
instead of the 0.1 s blocks a source delivers: the per-call overhead of the Python layer
then stops dominating. Live processing keeps the source's blocks (lowest latency).
Blocks that do not continue each other (lost data) are never merged, so the stages still
see, and report, every gap. Analogue blocks are merged into an :class:`AnalogRun` that
only refers to them: the pressure stage copies their codes once, into its own buffer.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass, fields, replace
from operator import attrgetter
from typing import Any

import numpy as np

from ..recording.blocks import AnalogBlock, AnalogChannel, Block, CounterBlock


@dataclass(frozen=True)
class AnalogRun:
    """Consecutive analogue blocks of one ADC (the same rate and channels, no sample lost
    between them), handed on as one item without copying their codes.

    Reads like the :class:`~crankpress.recording.blocks.AnalogBlock` it stands for.
    """

    blocks: tuple

    @property
    def channels(self) -> tuple:
        return self.blocks[0].channels

    @property
    def sample_rate_hz(self) -> float:
        return self.blocks[0].sample_rate_hz

    @property
    def first_sample(self) -> int:
        return self.blocks[0].first_sample

    @property
    def time_s(self) -> float:
        return self.blocks[0].time_s

    def __len__(self) -> int:
        return sum(len(b) for b in self.blocks)

    def channel_index(self, name: str) -> int:
        return self.blocks[0].channel_index(name)

    @property
    def parts(self) -> list:
        """The blocks' codes arrays, in order (no copy)."""
        return [b.codes for b in self.blocks]

    def to_block(self) -> AnalogBlock:
        """The run as one block (its codes concatenated: a copy)."""
        return replace(self.blocks[0], codes=np.concatenate(self.parts))


def _merge_counters(run: list) -> CounterBlock:
    if len(run) == 1:
        return run[0]
    return replace(run[0], ticks=np.concatenate([b.ticks for b in run]))


def _merge_analog(run: list) -> AnalogBlock | AnalogRun:
    return run[0] if len(run) == 1 else AnalogRun(tuple(run))


def _continues(prev: Any, block: CounterBlock | AnalogBlock) -> bool:  # prev: of block's type
    if isinstance(block, CounterBlock):
        return (prev.channel == block.channel and prev.kind == block.kind and prev.bits == block.bits
                and prev.first_edge + prev.ticks.shape[0] == block.first_edge)
    return (prev.sample_rate_hz == block.sample_rate_hz
            and prev.first_sample + prev.codes.shape[0] == block.first_sample
            and prev.codes.dtype == block.codes.dtype
            and _same_channels(prev.channels, block.channels))


def _same_channels(a: tuple[AnalogChannel, ...], b: tuple[AnalogChannel, ...]) -> bool:
    """Channel descriptions equal field by field (decoded blocks hold distinct objects;
    ``astuple`` would deep-copy every field)."""
    return a is b or (len(a) == len(b) and list(map(_fields_of, a)) == list(map(_fields_of, b)))


#: The fields of a channel description as a tuple (a C-level getter: this runs per block).
_fields_of = attrgetter(*(f.name for f in fields(AnalogChannel)))


def coalesce(blocks: Iterable[Block], span_s: float = 5.0) -> Iterator[Block | AnalogRun]:
    """Yield the raw blocks of ``blocks`` merged into runs of about ``span_s`` seconds.

    Counter blocks of one train are concatenated, analogue blocks that continue each
    other become an :class:`AnalogRun`; everything else passes through unchanged, in order
    after the merged runs that precede it.
    """
    runs: dict = {}  # key -> list of blocks
    order: list = []
    t0 = None

    def flush() -> Iterator[Block | AnalogRun]:
        for key in order:
            run = runs[key]
            yield _merge_counters(run) if key is not None else _merge_analog(run)
        runs.clear()
        order.clear()

    for block in blocks:
        if isinstance(block, CounterBlock):
            key = block.channel
        elif isinstance(block, AnalogBlock):
            key = None  # the ADC
        else:
            yield block
            continue
        run = runs.get(key)
        if run is not None and not _continues(run[-1], block):
            yield from flush()
            run = None
        if t0 is not None and block.time_s - t0 >= span_s:
            yield from flush()
            run = None
            t0 = None
        if run is None:
            runs[key] = [block]
            order.append(key)
        else:
            run.append(block)
        if t0 is None:
            t0 = block.time_s
    yield from flush()
