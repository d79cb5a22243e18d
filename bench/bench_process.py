"""Processing throughput at the nominal test point, against only reading the file.

Records the nominal 400-cycle recording (1000 rpm 10 Nm, 4 ADC channels at 100 kS/s,
~48 s) to a temporary MCAP, then measures (median of ``--repeat`` runs):

(a) reading, decompressing and decoding the raw topics (``/raw/adc``,
    ``/raw/encoder/rev``, ``/raw/encoder/deg``), in one thread;
(b) the whole processing from the file, exactly as ``crankpress process`` does it:
    :func:`crankpress.process.offline.process_file` into a derived file (reading, coalescing
    into runs of ``COALESCE_S`` seconds, the chain, writing), once with ``overlap=False`` (one
    thread) and once overlapped (reader and writer threads beside the chain: the default).

(a), (b) sequential and (b) overlapped run in turn, so that each (b) has an (a) measured next
to it on this noisy machine. Prints the real-time factor of each (b), the ratio (b)/(a) (the
median of the runs' ratios) and the acceptance line (>= 150x real time, <= 1.2, of the
overlapped (b)), the CPU time of both (b) (all threads, and in the processing's thread: what the wall
time comes down to with a core free for the other threads) and the stage split of the processing
(from a separate, instrumented run over the offline runs in memory). ``--gil`` also says how much
of the reader's time holds the GIL: the share of its time in zstd decompression and CRC (which
release it), and the reader's wall time in a thread beside a nogil numba busy loop against alone.

    python bench/bench_process.py [--cycles 400] [--repeat 5] [--gil]
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import statistics
import tempfile
import threading
import time
from pathlib import Path

from crankpress.acquire.capture import record
from crankpress.acquire.sim.testbed import SimTestBed
from crankpress.process import pipeline as P
from crankpress.process.calibration import calibrate_from_blocks
from crankpress.process.coalesce import coalesce
from crankpress.process.offline import COALESCE_S, process_file, raw_runs
from crankpress.recording.blocks import CounterBlock
from crankpress.recording.info import RecordingInfo
from crankpress.recording.reader import open_recording

RAW_TOPICS = ["/raw/adc", "/raw/encoder/rev", "/raw/encoder/deg"]
STAGES = ["edges_step", "revolutions_step", "kinematics_step", "pressure_step", "cycles_step",
          "_cycle_outputs", "cycle_metrics_array", "knock_array",
          "misfire_step"]


def read_only(path) -> int:
    n = 0
    for _topic, _t, _block in open_recording(path).iter_messages(RAW_TOPICS):
        n += 1
    return n


def read_and_process(path, encoder, dst, overlap: bool) -> int:
    """What `crankpress process FILE --encoder encoder.json` runs: the one function of process/offline.py
    that the command calls, into a derived file."""
    summary = process_file(path, dst, encoder=encoder, overwrite=True, overlap=overlap)
    return sum(summary.counts.values())


def read_and_chain(path, cfg) -> int:
    """The reading (in the reader thread, :func:`~crankpress.process.offline.raw_runs`) and the chain of
    ``crankpress process``, without writing a derived file: what (b) measured before it included the writing."""
    return sum(1 for _ in P.run(raw_runs(open_recording(path), RAW_TOPICS), cfg))


def paired_times(*fns, repeat: int) -> tuple[list, ...]:
    """``repeat`` wall timings of each of ``fns``, run in turn (s), their CPU times (all threads, s) and
    their CPU times in this thread (the processing's: the critical path when the cores are shared, s)."""
    walls: list[list] = [[] for _ in fns]
    cpus: list[list] = [[] for _ in fns]
    mains: list[list] = [[] for _ in fns]
    for _ in range(repeat):
        for fn, wall, cpu, main in zip(fns, walls, cpus, mains):
            m0, c0, t0 = time.thread_time(), time.process_time(), time.perf_counter()
            fn()
            wall.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
            main.append(time.thread_time() - m0)
    return (*walls, *cpus, *mains)


def median_time(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def stage_split(blocks, cfg) -> tuple[float, dict]:
    """Processing time of ``blocks`` in memory, and the time spent in each stage (s).

    ``_cycle_outputs`` includes ``cycle_metrics_array`` and ``knock_array``.
    """
    acc: collections.Counter = collections.Counter()
    originals = {name: getattr(P, name) for name in STAGES}

    def wrap(name, f):
        def g(*a, **k):
            t0 = time.perf_counter()
            r = f(*a, **k)
            acc[name] += time.perf_counter() - t0
            return r
        return g

    try:
        for name, f in originals.items():
            setattr(P, name, wrap(name, f))
        t0 = time.perf_counter()
        list(P.run(blocks, cfg))
        total = time.perf_counter() - t0
    finally:
        for name, f in originals.items():
            setattr(P, name, f)
    return total, dict(acc)


def gil_share(path) -> tuple[float, float, float, float]:
    """The reader's time (a, one thread, s), the share of it in zstd decompression and CRC (GIL
    released), and its wall time in a thread beside a nogil numba busy loop in this thread, with
    the loop's wall time beside it against alone (s)."""
    import zlib

    import numba
    import zstandard

    spent = [0.0]
    originals = (zstandard.decompress, zlib.crc32)

    def timed(f):
        def g(*a, **k):
            t0 = time.perf_counter()
            r = f(*a, **k)
            spent[0] += time.perf_counter() - t0
            return r
        return g

    zstandard.decompress, zlib.crc32 = (timed(f) for f in originals)
    try:
        t0 = time.perf_counter()
        read_only(path)
        t_read = time.perf_counter() - t0
    finally:
        zstandard.decompress, zlib.crc32 = originals

    @numba.njit(nogil=True)
    def busy(n):
        x = 0.0
        for i in range(n):
            x = (x * 1.000001 + i) % 7.0
        return x

    busy(10)
    n = 2_000_000
    t0 = time.perf_counter()
    for _ in range(40):
        busy(n)
    t_loop_alone = time.perf_counter() - t0
    reader_wall = [0.0]

    def reader() -> None:
        t1 = time.perf_counter()
        read_only(path)
        reader_wall[0] = time.perf_counter() - t1

    thread = threading.Thread(target=reader)
    t0 = time.perf_counter()
    thread.start()
    for _ in range(40):
        busy(n)
    t_loop = time.perf_counter() - t0
    thread.join()
    return t_read, spent[0] / t_read, reader_wall[0], t_loop - t_loop_alone


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cycles", type=int, default=400, help="engine cycles of the test point")
    ap.add_argument("--repeat", type=int, default=5, help="repetitions; the median is reported")
    ap.add_argument("--gil", action="store_true", help="also measure how much of the reader's time holds the GIL")
    args = ap.parse_args()

    cal = calibrate_from_blocks([b for b in SimTestBed(mode="coast_down").blocks() if isinstance(b, CounterBlock)])
    bed = SimTestBed(cycles=args.cycles, seed=0)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "nominal.mcap"
        record(bed, path, progress=False)
        rec = open_recording(path)
        cfg = P.PipelineConfig.for_recording(RecordingInfo.from_metadata(rec.metadata), calibration=cal)
        size_mb = path.stat().st_size / 1e6

        dst, encoder = Path(tmp) / "processed.mcap", Path(tmp) / "encoder.json"
        encoder.write_text(cal.to_json())
        # warm-up (numba compilation / cache load, file cache); (a) and (b) then run as in
        # `crankpress process`, without the whole recording held in memory beside them
        read_only(path)
        read_and_process(path, encoder, dst, overlap=False)
        read_and_process(path, encoder, dst, overlap=True)
        read_and_chain(path, cfg)
        reads, seqs, fulls, chains, _, cpu_seqs, cpu_fulls, _, _, main_seqs, main_fulls, _ = paired_times(
            lambda: read_only(path), lambda: read_and_process(path, encoder, dst, overlap=False),
            lambda: read_and_process(path, encoder, dst, overlap=True), lambda: read_and_chain(path, cfg),
            repeat=args.repeat)
        t_chain = statistics.median(chains)
        ratio_chain = statistics.median(c / a for a, c in zip(reads, chains))
        t_read, t_seq, t_full = statistics.median(reads), statistics.median(seqs), statistics.median(fulls)
        ratio = statistics.median(b / a for a, b in zip(reads, fulls))
        ratio_seq = statistics.median(b / a for a, b in zip(reads, seqs))
        gil = gil_share(path) if args.gil else None

        blocks = [b for _topic, _t, b in rec.iter_messages(RAW_TOPICS)]
        adc = [b for b in blocks if hasattr(b, "sample_rate_hz")]
        duration = sum(len(b) for b in adc) / adc[0].sample_rate_hz
        t_mem = median_time(lambda: list(P.run(coalesce(blocks, COALESCE_S), cfg)), args.repeat)
        t_live = median_time(lambda: list(P.run(blocks, cfg)), args.repeat)
        t_split, split = stage_split(list(coalesce(blocks, COALESCE_S)), cfg)
        no_misfire = dataclasses.replace(cfg, misfire=False)  # the misfire stage's cost, runs alternating
        with_mf, without_mf, *_ = paired_times(lambda: list(P.run(coalesce(blocks, COALESCE_S), cfg)),
                                                 lambda: list(P.run(coalesce(blocks, COALESCE_S), no_misfire)),
                                                 repeat=args.repeat)
        misfire_pct = 100.0 * statistics.median(a / b - 1.0 for a, b in zip(with_mf, without_mf))

    print(f"recording: {args.cycles} cycles, {duration:.2f} s of data, {len(blocks)} raw blocks, {size_mb:.1f} MB")
    print(f"(a) read + decompress + decode:      {t_read:7.3f} s")
    print(f"(b) crankpress process, one thread:  {t_seq:7.3f} s   -> {duration / t_seq:6.1f}x real time   "
          f"CPU {statistics.median(cpu_seqs):.3f} s   (b)/(a) {ratio_seq:.2f}")
    print(f"    CPU in the processing's thread: one thread {statistics.median(main_seqs):.3f} s, overlapped "
          f"{statistics.median(main_fulls):.3f} s (the rest ran in the reader and writer threads)")
    print(f"(b) crankpress process, overlapped:  {t_full:7.3f} s   -> {duration / t_full:6.1f}x real time   "
          f"CPU {statistics.median(cpu_fulls):.3f} s   (b)/(a) {ratio:.2f}")
    print(f"    overlapped / one thread, median of {args.repeat} pairs: "
          f"{statistics.median(f / q for q, f in zip(seqs, fulls)):.2f}")
    print(f"    read + process, no derived file written: {t_chain:7.3f} s   -> {duration / t_chain:6.1f}x real time   "
          f"(b)/(a) {ratio_chain:.2f}")
    print(f"    processing only (blocks in RAM): {t_mem:7.3f} s   -> {duration / t_mem:6.1f}x real time")
    print(f"    live, in the source's 0.1 s blocks: {t_live:7.3f} s   -> {duration / t_live:6.1f}x real time")
    print("stage split (s, one instrumented in-memory run over the offline runs; _cycle_outputs includes "
          "cycle_metrics_array):")
    for name in STAGES:
        print(f"    {name:18s} {split.get(name, 0.0):7.3f}")
    print(f"knock figures (knock_array, in _cycle_outputs): {100.0 * split.get('knock_array', 0.0) / t_split:.1f} % "
          "of that run (budget: 6 %)")
    print(f"misfire stage: {misfire_pct:+.1f} % of the processing time (blocks in RAM, median of {args.repeat} "
          f"pairs with and without it; budget <= 3 %)")
    if gil is not None:
        t_alone, released, t_beside, loop_slower = gil
        print(f"GIL: the reader alone {t_alone:.3f} s, {100 * released:.0f} % of it in zstd decompression and CRC "
              f"(GIL released), so {100 * (1 - released):.0f} % holding the GIL; beside a nogil numba busy loop "
              f"it takes {t_beside:.3f} s and the loop {loop_slower:+.3f} s longer than alone")
    ok = duration / t_full >= 150.0 and ratio <= 1.2
    print("acceptance ((b) overlapped >= 150x real time, (b)/(a) <= 1.2, median of pairs):",
          "met" if ok else "NOT met")

if __name__ == "__main__":
    main()
