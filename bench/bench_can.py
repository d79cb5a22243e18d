"""CAN tooth-stream adapter throughput: a 60-2 wheel at 7000 rpm (6767 teeth/s).

Frames of the simulated ECU (classic: 2 teeth per 8-byte frame, 3383 frames/s; CAN FD:
8 teeth per frame) for ``--seconds`` of engine running are put through

* ``decoder``: ToothStreamDecoder alone (frames already in memory);
* ``live``: python-can virtual bus -> CanToothSource -> Recorder (MCAP on disk), the
  whole live path on one core (the frames are queued on the bus beforehand);

and, as a same-run baseline, a bare ``bus.recv()`` loop over the same frames. Each line
prints the real-time factor (seconds of engine data per wall-clock second): the
acceptance target is >= 5x.

    python bench/bench_can.py [--seconds 10]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import can

from crankpress.acquire.can_frames import FrameLayout
from crankpress.acquire.can_source import CanToothSource
from crankpress.acquire.can_stream import ToothStreamDecoder
from crankpress.acquire.sim.ecu import EcuConfig, SimEcu, ToothWheelConfig, constant_speed_tooth_times
from crankpress.recording.recorder import Recorder

RPM = 7000.0


def frames_for(seconds: float, fd: bool):
    wheel = ToothWheelConfig()
    t, pos = constant_speed_tooth_times(RPM, int(seconds * RPM / 60.0), wheel)
    ecu = SimEcu(t, pos, wheel=wheel, layout=FrameLayout(fd=fd),
                 ecu=EcuConfig(timer_hz=80_000_000 if fd else 10_000_000))
    return ecu.frames(), float(t[-1]), t.size


def bench_decoder(frames, layout):
    dec = ToothStreamDecoder(layout)
    t0 = time.perf_counter()
    for m in frames:
        dec.feed_message(m)
    dec.finish()
    return time.perf_counter() - t0


def _queue(frames, channel):
    tx = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
    return tx


def bench_recv(frames, channel):
    rx = can.Bus(interface="virtual", channel=channel)
    tx = _queue(frames, channel)
    for m in frames:
        tx.send(m)
    t0 = time.perf_counter()
    for _ in range(len(frames)):
        rx.recv(timeout=1.0)
    wall = time.perf_counter() - t0
    rx.shutdown()
    tx.shutdown()
    return wall


def bench_live(frames, layout, channel, duration_s, out: Path):
    src = CanToothSource("virtual", channel, layout=layout, duration_s=duration_s,
                         idle_timeout_s=0.5)
    tx = _queue(frames, channel)
    for m in frames:
        tx.send(m)
    t0 = time.perf_counter()
    with src, Recorder(out, {"source": {"name": "can"}}) as rec:
        for block in src.blocks():
            rec.write(block)
    wall = time.perf_counter() - t0
    tx.shutdown()
    return wall


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="engine running time, s")
    args = ap.parse_args()
    teeth_per_s = RPM / 60.0 * 58
    print(f"60-2 wheel at {RPM:g} rpm: {teeth_per_s:.0f} teeth/s, {args.seconds:g} s of data")
    with tempfile.TemporaryDirectory() as d:
        for fd in (False, True):
            layout = FrameLayout(fd=fd)
            frames, span_s, n_teeth = frames_for(args.seconds, fd)
            bench_decoder(frames[:2000], layout)  # warm-up (numba)
            name = "CAN FD" if fd else "classic"
            base = bench_recv(frames, f"bench-recv-{fd}")
            dec = bench_decoder(frames, layout)
            live = bench_live(frames, layout, f"bench-live-{fd}", span_s, Path(d) / f"{fd}.mcap")
            print(f"{name:>8}: {len(frames)} frames ({len(frames) / span_s:.0f}/s), {n_teeth} teeth")
            print(f"{'':>10}baseline bus.recv only   {span_s / base:8.1f}x real time")
            print(f"{'':>10}decoder only             {span_s / dec:8.1f}x real time "
                  f"({n_teeth / dec / 1e3:.0f} k teeth/s)")
            print(f"{'':>10}live: bus+decoder+MCAP   {span_s / live:8.1f}x real time "
                  f"(target >= 5x; {live / base:.2f}x the baseline's wall time)")


if __name__ == "__main__":
    main()
