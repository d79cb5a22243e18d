"""Recorder throughput at the paper's full acquisition rate.

8 analogue channels x 2.5 MS/s int16 plus both encoder counter trains (360 ppr and
1 ppr at 1000 rpm), in 0.1 s blocks, written through the real Recorder (protobuf + zstd
chunks + index). Prints the real-time factor and, as a same-run baseline, the cost of
only writing the same raw bytes to disk and of only zstd-compressing them.

    python bench/bench_recorder.py [--seconds 10]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import zstandard

from crankpress.recording import blocks as B
from crankpress.recording.recorder import Recorder

FS, NCH, BLOCK_S = 2.5e6, 8, 0.1


def make_blocks(seconds: float, seed: int = 0):
    """Realistic raw blocks: pressure-like waveforms with noise, quantised to 14 bits."""
    rng = np.random.default_rng(seed)
    n = int(FS * BLOCK_S)
    chans = tuple(B.AnalogChannel(f"ai{i}", "bar", 20 / 2**14, 0.0, 15.0, 0.0) for i in range(NCH))
    out = []
    t_ticks = 0
    for k in range(int(seconds / BLOCK_S)):
        t = (k * n + np.arange(n)) / FS
        wave = 2.0 * np.exp(-(((t * 25) % 1.0 - 0.5) ** 2) / 0.002)
        volts = wave[:, None] + rng.normal(0, 0.003, (n, NCH))
        codes = np.clip(np.round(volts / 20 * 2**14), -8192, 8191).astype(np.int16)
        out.append(B.AnalogBlock(chans, FS, k * n, codes, k * BLOCK_S))
        periods = 13333 + rng.integers(-300, 300, 600)
        ticks = ((t_ticks + np.cumsum(periods)) % 2**32).astype(np.uint32)
        t_ticks += int(periods.sum())
        out.append(B.CounterBlock("deg", B.CounterKind.EDGE_TIMESTAMP, 80e6, 32, 600 * k, ticks, k * BLOCK_S))
        if k % 6 == 0:
            out.append(B.CounterBlock("rev", B.CounterKind.EDGE_TIMESTAMP, 80e6, 32, k // 6,
                                      ticks[:1].copy(), k * BLOCK_S))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=10.0, help="seconds of acquisition to record")
    ap.add_argument("--repeat", type=int, default=3, help="repetitions; the median is reported")
    args = ap.parse_args()
    blocks = make_blocks(args.seconds)
    raw = sum(b.codes.nbytes if hasattr(b, "codes") else b.ticks.nbytes for b in blocks)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench.mcap"
        times = []
        for _rep in range(args.repeat):
            path.unlink(missing_ok=True)
            t0 = time.perf_counter()
            with Recorder(path) as rec:
                for b in blocks:
                    rec.write(b)
            times.append(time.perf_counter() - t0)
        t_rec = sorted(times)[len(times) // 2]
        size = path.stat().st_size
        t0 = time.perf_counter()
        with open(Path(tmp) / "raw.bin", "wb") as f:
            for b in blocks:
                f.write((b.codes if hasattr(b, "codes") else b.ticks).tobytes())
        t_raw = time.perf_counter() - t0
        t0 = time.perf_counter()
        zstd = zstandard.ZstdCompressor(level=1)  # the recorder's level
        for b in blocks:
            zstd.compress((b.codes if hasattr(b, "codes") else b.ticks).tobytes())
        t_zstd = time.perf_counter() - t0
    print(f"data: {args.seconds:g} s of 8 ch x 2.5 MS/s int16 + counters = {raw / 1e6:.0f} MB raw, "
          f"{size / 1e6:.0f} MB recorded")
    print(f"recorder (median of {args.repeat}): {t_rec:6.2f} s  -> {args.seconds / t_rec:5.1f}x real time "
          f"({raw / t_rec / 1e6:.0f} MB/s)")
    print(f"baseline raw write: {t_raw:6.2f} s  (recorder / raw write = {t_rec / t_raw:.1f})")
    print(f"baseline zstd only: {t_zstd:6.2f} s  (recorder / zstd only = {t_rec / t_zstd:.2f})")
    print(f"requirement: >= 3x real time -> {'PASS' if args.seconds / t_rec >= 3 else 'FAIL'}")


if __name__ == "__main__":
    main()
