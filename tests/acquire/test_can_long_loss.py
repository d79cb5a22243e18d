"""A loss of 128 tooth frames or more in a row (a bus off, an adapter's overrun) on a live CAN tooth
stream: the 8-bit sequence number wraps every 256 frames, so it cannot show such a loss alone (before:
marked as ``late_frames`` and the teeth after it numbered as if none were lost, or not marked at all for
256). The decoder counts it from the device timer, in whole turns of the sequence: every lost frame
counted, every tooth after it at its true number and time. On wheels and speeds other than the default."""

from __future__ import annotations

import numpy as np
import pytest
from helpers.can_logs import CLASSIC, FD, fault_totals, of, teeth_of

from crankpress.acquire.can_frames import unpack_fd
from crankpress.acquire.can_stream import HIDDEN_LOSS_FRAMES, ToothStreamDecoder
from crankpress.acquire.sim.ecu import EcuConfig, SimEcu, ToothWheelConfig, constant_speed_tooth_times
from crankpress.recording.blocks import Marker


def _ecu(fd: bool, pattern: str, rpm: float, revs: int) -> SimEcu:
    wheel = ToothWheelConfig(pattern=pattern, first_tooth_deg=137.5)
    t, pos = constant_speed_tooth_times(rpm, revs, wheel)
    # 24-bit classic timer at 10 MHz (a period of 1.68 s), 32-bit FD at 80 MHz; both start near a wrap
    ecu = (EcuConfig(timer_hz=80_000_000, start_ticks=2**32 - 40_000_000, fd_teeth=6) if fd
           else EcuConfig(timer_hz=10_000_000, start_ticks=2**24 - 3_000_000))
    return SimEcu(t, pos, wheel=wheel, ecu=ecu, layout=FD if fd else CLASSIC)


def _decode(frames, layout):
    dec = ToothStreamDecoder(layout)
    out = []
    for m in frames:
        out += dec.feed_message(m)
    return dec, out + dec.finish()


@pytest.mark.parametrize("fd", [False, True], ids=["classic", "fd"])
@pytest.mark.parametrize("pattern, rpm", [("36-2-1", 3200.0), ("60-2", 2200.0)])
@pytest.mark.parametrize("n_lost", [100, 124, 128, 200, 256, 300, 512])
def test_a_long_loss_is_counted_whole_and_never_bridged(fd, pattern, rpm, n_lost):
    layout = FD if fd else CLASSIC
    per_frame = 6 if fd else 2
    wheel = ToothWheelConfig(pattern=pattern)
    revs = -(-(n_lost + 400) * per_frame // (wheel.teeth - wheel.missing))
    e = _ecu(fd, pattern, rpm, revs)
    frames = e.frames()
    tooth = [i for i, m in enumerate(frames) if m.arbitration_id == layout.tooth_id]
    first = 150 + 7  # a run of frames from the 157th tooth frame on: its sequence numbers cross a wrap
    dropped = set(tooth[first:first + n_lost])
    lost_teeth = sum(len(unpack_fd(bytes(frames[i].data))[2]) if fd else 2 for i in dropped)
    assert lost_teeth == per_frame * n_lost
    dec, out = _decode([m for i, m in enumerate(frames) if i not in dropped], layout)
    totals = fault_totals(out)
    assert {k: v for k, v in totals.items() if k != "timer_wrap"} == {"lost_frames": n_lost, "lost_teeth": lost_teeth}
    idx, unwrapped, _ = teeth_of(out)
    assert idx.size + lost_teeth == e.t_s.size
    assert np.array_equal(np.setdiff1d(np.arange(e.t_s.size), idx).size, lost_teeth)
    # every tooth at its own number: its time since the first is the simulator's, within a tick
    err = unwrapped / e.ecu.timer_hz - (e.t_s[idx] - e.t_s[idx[0]])
    assert np.abs(err).max() <= 1.0 / e.ecu.timer_hz * (1 + 1e-6)
    # one marker of the loss, never one of count 0
    marks = [m for m in of(out, Marker) if m.kind == "lost_frames"]
    assert all(int(m.extra["count"]) > 0 for m in marks)
    if n_lost >= HIDDEN_LOSS_FRAMES:
        assert any("counted from the device timer" in m.detail for m in marks)


def test_late_and_repeated_frames_are_still_told_from_a_long_loss():
    """A frame 40 frames late (after it was declared lost) and one sent again 100 frames later (their
    sequence numbers lie behind, their timer values too): late and duplicate, as before, not a loss."""
    e = _ecu(False, "36-2-1", 2700.0, 120)
    frames = e.frames()
    tooth = [i for i, m in enumerate(frames) if m.arbitration_id == CLASSIC.tooth_id]
    late = frames[tooth[300]]
    faulty = [m for i, m in enumerate(frames) if i != tooth[300]]
    faulty.insert(faulty.index(frames[tooth[340]]) + 1, late)
    faulty.insert(faulty.index(frames[tooth[500]]) + 1, frames[tooth[400]])
    dec, out = _decode(faulty, CLASSIC)
    totals = fault_totals(out)
    assert {k: v for k, v in totals.items() if k != "timer_wrap"} == {
        "lost_frames": 1, "lost_teeth": 2, "late_frames": 1, "duplicate_frames": 1}
    idx, unwrapped, _ = teeth_of(out)
    assert idx.size == e.t_s.size - 2
    err = unwrapped / e.ecu.timer_hz - (e.t_s[idx] - e.t_s[idx[0]])
    assert np.abs(err).max() <= 1.0 / e.ecu.timer_hz * (1 + 1e-6)
