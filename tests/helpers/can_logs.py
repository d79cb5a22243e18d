"""Shared pieces of the CAN tests: a simulated ECU run and block comparison."""

import functools

import numpy as np

from crankpress.acquire.can_frames import FrameLayout
from crankpress.acquire.sim.ecu import EcuConfig, SimEcu
from crankpress.acquire.sim.testbed import SimTestBed
from crankpress.recording.blocks import CanFrameBlock, Marker, ToothBlock

CLASSIC = FrameLayout()
FD = FrameLayout(fd=True)


@functools.cache
def ecu(fd: bool = False) -> SimEcu:
    """60-2 wheel on the simulated engine (1500 rpm, 24 cycles), timer starting near a wrap."""
    tb = SimTestBed(speed_rpm=1500.0, load_nm=10.0, cycles=24, seed=3)
    cfg = (EcuConfig(timer_hz=80_000_000, start_ticks=2**32 - 40_000_000) if fd
           else EcuConfig(timer_hz=10_000_000, start_ticks=2**24 - 5_000_000))
    return SimEcu.from_testbed(tb, ecu=cfg, layout=FD if fd else CLASSIC)


def of(blocks, cls):
    return [b for b in blocks if isinstance(b, cls)]


def teeth_of(blocks):
    """(tooth index, unwrapped ticks since the first tooth, gap) over all ToothBlocks."""
    tbs = of(blocks, ToothBlock)
    idx = np.concatenate([b.first_tooth + np.arange(len(b)) for b in tbs])
    raw = np.concatenate([b.ticks for b in tbs]).astype(np.int64)
    mod = 1 << tbs[0].bits
    unwrapped = np.concatenate([[0], np.cumsum(np.mod(np.diff(raw), mod))])
    gap = np.concatenate([b.gap for b in tbs])
    return idx, unwrapped, gap


def fault_totals(blocks):
    out = {}
    for m in of(blocks, Marker):
        out[m.kind] = out.get(m.kind, 0) + int(m.extra["count"])
    return out


def assert_blocks_equal(a, b, time_atol=2e-6):
    """Same blocks in the same order; CAN receive times equal within ``time_atol`` s."""
    assert [type(x).__name__ for x in a] == [type(y).__name__ for y in b]
    for x, y in zip(a, b):
        if isinstance(x, CanFrameBlock):
            for f in ("arbitration_id", "dlc", "data", "is_fd", "is_extended"):
                assert np.array_equal(getattr(x, f), getattr(y, f)), f
            assert x.channel == y.channel
            np.testing.assert_allclose(x.timestamp_s, y.timestamp_s, rtol=0, atol=time_atol)
        elif isinstance(x, ToothBlock):
            assert (x.channel, x.timer_hz, x.bits, x.first_tooth, x.teeth, x.missing, x.time_s) == \
                   (y.channel, y.timer_hz, y.bits, y.first_tooth, y.teeth, y.missing, y.time_s)
            assert np.array_equal(x.ticks, y.ticks) and np.array_equal(x.gap, y.gap)
        else:
            assert (x.kind, x.detail, x.topic, x.extra, x.time_s) == (y.kind, y.detail, y.topic, y.extra, y.time_s)
