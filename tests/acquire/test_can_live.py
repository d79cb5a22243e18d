"""Live CAN path: simulated ECU -> python-can virtual bus -> adapter -> MCAP."""

import can
import numpy as np
import pytest
from helpers.can_logs import CLASSIC, FD, ecu, fault_totals, of, teeth_of
from helpers.wheels import ripple_truth, truth_blocks, truth_rpm

from crankpress.acquire.can_source import CanToothSource
from crankpress.acquire.can_stream import ToothStreamDecoder
from crankpress.acquire.capture import record
from crankpress.acquire.sim.ecu import SimEcu, ToothWheelConfig, inject_faults, tooth_times_from_truth
from crankpress.acquire.sources import SourceError
from crankpress.process.teeth import teeth_init, teeth_step
from crankpress.recording.blocks import CanFrameBlock, Marker, ToothBlock
from crankpress.recording.reader import open_recording
from crankpress.wheel import Wheel


def _live(frames, layout, channel, tmp_path, **kwargs):
    src = CanToothSource("virtual", channel, layout=layout, idle_timeout_s=0.3, **kwargs)
    tx = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
    try:
        for m in frames:
            tx.send(m)
        out = tmp_path / f"{channel}.mcap"
        with src:
            summary = record(src, out, progress=False)
    finally:
        tx.shutdown()
    return open_recording(out), src.decoder, summary


def _blocks(rec):
    return [b for _, _, b in rec.iter_messages()]


@pytest.mark.parametrize("fd", [False, True], ids=["classic", "fd"])
def test_live_tooth_times_equal_simulator_within_quantisation(tmp_path, fd):
    e = ecu(fd)
    rec, dec, _ = _live(e.frames(), FD if fd else CLASSIC, f"live-{fd}", tmp_path)
    blocks = _blocks(rec)
    idx, unwrapped, gap = teeth_of(blocks)
    assert np.array_equal(idx, np.arange(e.t_s.size))
    t_rec = unwrapped / e.ecu.timer_hz
    err = t_rec - (e.t_s - e.t_s[0])
    tick = 1.0 / e.ecu.timer_hz
    assert np.abs(err).max() <= tick * (1 + 1e-6)  # floor() of both ends: |error| < 1 tick
    assert np.array_equal(gap.astype(bool), e.gap)
    where = np.flatnonzero(gap)
    assert where.size >= 47 and np.all(np.diff(where) == 58)  # one gap per revolution (48 revs)
    # the raw frames are recorded as well, byte for byte
    frames = of(blocks, CanFrameBlock)
    assert sum(len(b) for b in frames) == len(e.frames())
    data = np.concatenate([b.data for b in frames]).tobytes()
    assert data == b"".join(bytes(m.data) for m in e.frames())
    # timer wraps are counted and marked: exactly the decreases of the carried timer bits
    raw = (e.ticks % (1 << (32 if fd else 24))).astype(np.int64)
    wraps = int(np.sum(np.diff(raw) < 0))
    assert wraps >= 1 and fault_totals(blocks) == {"timer_wrap": wraps}
    topics = {t.topic for t in rec.topics()}
    assert {"/raw/teeth/crank", f"/raw/can/live-{fd}", "/events"} <= topics


@pytest.mark.parametrize("fd", [False, True], ids=["classic", "fd"])
def test_injected_faults_are_reported_exactly(tmp_path, fd):
    e = ecu(fd)
    lay = FD if fd else CLASSIC
    frames, expected = inject_faults(e.frames(), tooth_id=lay.tooth_id, n_drop=4,
                                     n_duplicate=3, n_swap=5, seed=11)
    rec, dec, _ = _live(frames, lay, f"faults-{fd}", tmp_path)
    blocks = _blocks(rec)
    totals = fault_totals(blocks)
    for kind, n in expected.items():
        assert totals[kind] == n, kind
    assert totals.get("late_frames", 0) == 0 and totals.get("bad_frame", 0) == 0
    # lost teeth are accounted for, and every tooth that arrived is right
    idx, unwrapped, gap = teeth_of(blocks)
    lost = totals["lost_teeth"]
    assert idx.size + lost == e.t_s.size
    n_per = e.ecu.fd_teeth if fd else 2
    assert lost == 4 * n_per  # no dropped frame was the short last one
    err = unwrapped / e.ecu.timer_hz - (e.t_s[idx] - e.t_s[0])
    assert np.abs(err).max() <= 1.0 / e.ecu.timer_hz * (1 + 1e-6)
    # a new ToothBlock starts after each loss: first_tooth jumps, never bridged
    tbs = of(blocks, ToothBlock)
    jumps = sum(1 for a, b in zip(tbs, tbs[1:]) if b.first_tooth != a.first_tooth + len(a))
    assert jumps == 4


def test_out_of_order_is_repaired_not_lost():
    e = ecu(False)
    frames, _ = inject_faults(e.frames(), tooth_id=CLASSIC.tooth_id, n_swap=6, seed=2)
    dec = ToothStreamDecoder(CLASSIC)
    out = []
    for m in frames:
        out += dec.feed_message(m)
    out += dec.finish()
    idx, _, _ = teeth_of(out)
    assert np.array_equal(idx, np.arange(e.t_s.size))  # every tooth, in order
    assert dec.counts["out_of_order_frames"] == 6 and dec.counts["lost_frames"] == 0


def test_late_frame_beyond_reorder_depth_is_flagged():
    e = ecu(False)
    frames = e.frames()
    tooth = [i for i, m in enumerate(frames) if m.arbitration_id == CLASSIC.tooth_id]
    late = frames.pop(tooth[5])
    frames.insert(tooth[30], late)
    dec = ToothStreamDecoder(CLASSIC, reorder_depth=4)
    for m in frames:
        dec.feed_message(m)
    dec.finish()
    assert dec.counts["lost_frames"] == 1 and dec.counts["late_frames"] == 1


def test_cannot_open_unknown_interface():
    from crankpress.acquire.sources import SourceError

    with pytest.raises(SourceError, match="cannot open CAN interface 'nosuchbus'"):
        CanToothSource("nosuchbus", "x")


# ---- the crank wheel of a live stream ------------------------------------------------------
def _wheel_ecu(pattern, revs=14):
    """A three-cylinder at 2400 rpm (1.5th-order ripple of 2 %) on ``pattern``, as the ECU sends it."""
    theta, t, w = ripple_truth(1.5, 2400.0, 0.02, revs=revs)
    cfg = ToothWheelConfig(pattern=pattern, first_tooth_deg=47.0)
    return SimEcu(*tooth_times_from_truth(truth_blocks(theta, t, w), cfg), wheel=cfg), (theta, t)


@pytest.mark.parametrize("stated", [None, "36-2-1"], ids=["detected", "stated"])
def test_live_multi_gap_wheel_recorded_with_its_pattern(tmp_path, stated):
    e, (theta, t) = _wheel_ecu("36-2-1")
    rec, dec, _ = _live(e.frames(), CLASSIC, f"w3621-{stated}", tmp_path, crank_wheel=stated)
    blocks = _blocks(rec)
    tbs = of(blocks, ToothBlock)
    assert {b.pattern for b in tbs} == {"36-2-1"} and tbs[0].wheel == Wheel.from_pattern("36-2-1")
    assert sum(len(b) for b in tbs) == e.t_s.size  # the blocks held for the check are all recorded
    assert not [m for m in of(blocks, Marker) if m.kind in ("wheel_not_checked", "status_mismatch")]
    st, outs = teeth_init(wheel=tbs[0].wheel), []
    for b in tbs:
        st, r = teeth_step(st, b)
        outs.append(r)
    valid = np.concatenate([r.valid for r in outs])
    start = np.concatenate([r.start_ticks for r in outs])[valid] / tbs[0].timer_hz + e.t_s[0]
    end = np.concatenate([r.end_ticks for r in outs])[valid] / tbs[0].timer_hz + e.t_s[0]
    rpm = 60.0 * valid.sum() / float(np.sum(end - start))
    assert valid.mean() >= 0.95 and valid.sum() >= 11
    assert abs(rpm / truth_rpm(theta, t, start, end) - 1.0) < 5e-4


@pytest.mark.parametrize("stated, shows", [("36-1", "36-2-1"), ("36-2-2-2", "36-2-1"), ("60-2", "36-2-1")])
def test_live_stream_contradicting_the_stated_wheel_is_refused(tmp_path, stated, shows):
    e, _ = _wheel_ecu("36-2-1")
    out = tmp_path / "refused.mcap"
    with pytest.raises(SourceError, match=f"virtual:refuse-{stated}: --crank-wheel states {stated}, the tooth "
                                          f"times show {shows} .*state --crank-wheel {shows}"):
        _live(e.frames(), CLASSIC, f"refuse-{stated}", tmp_path, crank_wheel=stated)
    assert not out.exists() and not list(tmp_path.glob("*.mcap"))


def test_live_wheel_unchecked_on_a_short_stream(tmp_path):
    """Two revolutions cannot show the wheel: recorded as stated, with a marker saying so."""
    e, _ = _wheel_ecu("36-2-1", revs=2)
    rec, _, _ = _live(e.frames(), CLASSIC, "short", tmp_path, crank_wheel="36-1")
    blocks = _blocks(rec)
    marks = [m for m in of(blocks, Marker) if m.kind == "wheel_not_checked"]
    assert len(marks) == 1 and "recorded as 36-1 wheel, unchecked" in marks[0].detail
    assert sum(len(b) for b in of(blocks, ToothBlock)) == e.t_s.size


def test_live_bad_wheel_pattern_is_one_clear_error():
    with pytest.raises(SourceError, match="--crank-wheel: .*symmetric"):
        CanToothSource("virtual", "badwheel", crank_wheel="36-2-2")


@pytest.mark.slow
def test_live_recording_that_received_nothing_keeps_no_file(tmp_path):
    """A live CAN recording on a bus with no traffic, ended by its idle time-out: no file (not even an
    empty one that `info` would accept), and the error names the source and how long it waited."""
    from crankpress.acquire.capture import NothingReceived

    src = CanToothSource("virtual", "silent", idle_timeout_s=0.3, start_timeout_s=1.0)
    out = tmp_path / "x.mcap"
    with src, pytest.raises(NothingReceived, match=r"received nothing in [0-9.]+ s from can virtual:silent: "
                                                   r"no file kept"):
        record(src, out, progress=False, keep_partial_as=tmp_path / "x.incomplete.mcap")
    assert not list(tmp_path.iterdir())


@pytest.mark.slow
def test_live_cli_recording_stopped_by_sigint_with_nothing_received(tmp_path):
    """`record --source can` on a silent virtual bus, stopped by SIGINT: exit non-zero with the one-line
    message, no `.incomplete.mcap` left."""
    import os
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "x.mcap"
    proc = subprocess.Popen([sys.executable, "-m", "crankpress", "record", "--source", "can", "--interface", "virtual",
                             "--channel", "silent_cli", "--idle-timeout", "60", "-o", str(out), "-q"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while not list(tmp_path.glob("x.mcap.*.partial")) and time.monotonic() < deadline:
        time.sleep(0.1)  # the recorder has opened its file: the source is listening
    time.sleep(0.5)
    assert proc.poll() is None, proc.communicate()
    os.kill(proc.pid, signal.SIGINT)
    _, stderr = proc.communicate(timeout=60)
    assert proc.returncode not in (0, 130), stderr
    assert "Traceback" not in stderr
    assert "received nothing in" in stderr and "from can virtual:silent_cli: no file kept" in stderr
    assert not list(tmp_path.iterdir())
