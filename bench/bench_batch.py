"""Batch throughput on Dask distributed: 1 worker against 2, and what a recording costs in a batch.

Simulates the recordings once into a temporary folder (speeds 1000-3000 rpm, loads 5-20 Nm, a seed
each) with an encoder calibration from a simulated coast-down, then, for each worker count in turn
(``--workers``, alternating within every one of ``--repeat`` rounds, so that each figure has the
others of its round measured beside it on this shared machine):

(0) *plain*: the recordings shared out between as many plain processes (no Dask), warmed, then
    processing side by side: what the machine's cores give at the moment, the ceiling of (b)'s speed-up;
(a) *cold*: a LocalCluster started (as ``crankpress batch --scheduler local:N`` starts it) and
    :func:`crankpress.process.batch.run_batch` run on it with ``crankpress batch``'s warm-up
    (:func:`crankpress.cli.batch.warm_worker`: numba's kernels loaded once a worker): what a user's
    batch costs from nothing, start-up included;
(b) *warm*: the same batch again on that cluster (``force``): the campaign's steady throughput.

Beside them, in this process without Dask: each recording through
:func:`crankpress.process.offline.process_file` (the processing alone, warm).

Prints per worker count the wall times, the time a recording spends in a worker (``task_s``: the
processing, the SHA-256, the table partition, the manifest) and the per-recording overhead,
``(wall time x workers - sum of task_s) / recordings``: the worker time a recording costs beyond its
own task (scheduling, transfers, start-up and warm-up shared out). Then the speed-up of the last
worker count over the first (acceptance: >= 1.6x with 2 workers on 2 cores, warm) and, with
``--many`` (200 recordings of 0.3 s), whether the overhead of a cold batch on 2 workers is under 0.3 s.

    python bench/bench_batch.py [--recordings 8] [--seconds 4] [--workers 1,2] [--repeat 1]
    python bench/bench_batch.py --many
"""

from __future__ import annotations

import argparse
import logging
import os
import statistics
import tempfile
import time
from pathlib import Path

from crankpress.acquire.capture import record
from crankpress.acquire.sim.testbed import SimTestBed
from crankpress.cli.batch import warm_worker
from crankpress.process.batch import BatchSummary, run_batch, usable_cores, worker_memory_limit
from crankpress.process.calibration import calibrate_from_blocks
from crankpress.process.offline import process_file
from crankpress.recording.blocks import CounterBlock
from crankpress.recording.info import read_info

SPEEDS_RPM = (1000.0, 1500.0, 2000.0, 2500.0, 3000.0)
LOADS_NM = (5.0, 10.0, 20.0)
#: Acceptance: the speed-up of 2 workers over 1 (warm), and the overhead of a recording in a cold batch
#: of short recordings on 2 workers, s.
MIN_SPEEDUP, MAX_OVERHEAD_S = 1.6, 0.3


def make_recordings(folder: Path, n: int, seconds: float) -> list[Path]:
    """``n`` simulated test points of about ``seconds`` each (whole engine cycles, at least 2)."""
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for i in range(n):
        rpm = SPEEDS_RPM[i % len(SPEEDS_RPM)]
        cycles = max(2, round(seconds * rpm / 120.0))
        path = folder / f"point{i:04d}_{rpm:.0f}rpm.mcap"
        record(SimTestBed(speed_rpm=rpm, load_nm=LOADS_NM[i % len(LOADS_NM)], cycles=cycles, seed=i), path,
               progress=False)
        paths.append(path)
    return paths


def overhead_s(wall_s: float, workers: int, s: BatchSummary) -> float:
    """Worker time a recording costs beyond its own task: ``(wall x workers - sum task_s) / recordings``, s."""
    return (wall_s * workers - sum(s.task_s.values())) / len(s.task_s)


def batch_on_cluster(inputs: list[Path], out: Path, encoder: Path, workers: int) -> tuple:
    """(cold wall s, its summary, warm wall s, its summary, the workers' CPU time in the warm batch s) of
    ``inputs`` on a new LocalCluster of ``workers``."""
    from distributed import Client, LocalCluster

    t0 = time.perf_counter()
    with LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address=None, silence_logs=logging.CRITICAL,
                      memory_limit=worker_memory_limit(workers)) as cluster:
        address = cluster.scheduler_address
        results = []
        for name in ("cold", "warm"):
            with Client(address) as client:
                cpu0 = sum(client.run(time.process_time).values())
            s = run_batch(inputs, out / f"{name}{workers}", encoder=encoder, scheduler=address, force=True,
                          progress=False, warm=warm_worker)
            if len(s.processed) != len(inputs):
                raise SystemExit(f"{name} batch on {workers} workers: {len(s.processed)} of {len(inputs)} processed; "
                                 f"failed: {s.failed[:3]}")
            with Client(address) as client:
                cpu_s = sum(client.run(time.process_time).values()) - cpu0
            results.append((time.perf_counter() - t0 if name == "cold" else s.wall_s, s, cpu_s))
    (cold_s, cold, _), (warm_s, warm, warm_cpu_s) = results
    return cold_s, cold, warm_s, warm, warm_cpu_s


def _plain_worker(paths: list[Path], encoder: Path, out: Path, barrier) -> float:
    """One plain process of :func:`plain_processes`: warmed, then (all at once) its recordings, s."""
    warm_worker()
    barrier.wait()
    t = time.perf_counter()
    for p in paths:
        process_file(p, out / p.name, encoder=encoder, overwrite=True)
    return time.perf_counter() - t


def plain_processes(inputs: list[Path], encoder: Path, out: Path, workers: int) -> float:
    """Wall time, s, of ``workers`` plain processes (no Dask) processing ``inputs`` between them side by side,
    each warmed first: what the machine's cores give now, the ceiling of any batch's speed-up."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    out.mkdir(parents=True, exist_ok=True)
    ctx = multiprocessing.get_context("spawn")
    with ctx.Manager() as manager, ProcessPoolExecutor(workers, mp_context=ctx) as pool:
        barrier = manager.Barrier(workers)
        return max(pool.map(_plain_worker, [inputs[i::workers] for i in range(workers)], [encoder] * workers,
                            [out] * workers, [barrier] * workers))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--many", action="store_true", help="200 recordings of 0.3 s on 2 workers (the overhead)")
    ap.add_argument("--recordings", type=int, help="recordings (default 8; --many: 200)")
    ap.add_argument("--seconds", type=float, help="simulated time of a recording, s (default 4; --many: 0.3)")
    ap.add_argument("--workers", help="worker counts, comma-separated (default 1,2; --many: 2)")
    ap.add_argument("--repeat", type=int, default=1, help="rounds; the median is reported")
    args = ap.parse_args()
    n = args.recordings or (200 if args.many else 8)
    seconds = args.seconds or (0.3 if args.many else 4.0)
    counts = [int(w) for w in (args.workers or ("2" if args.many else "1,2")).split(",")]

    with tempfile.TemporaryDirectory(prefix="bench-batch-") as tmp:
        d = Path(tmp)
        t0 = time.perf_counter()
        coast = [b for b in SimTestBed(mode="coast_down").blocks() if isinstance(b, CounterBlock)]
        encoder = d / "encoder.json"
        calibrate_from_blocks(coast).save(encoder)
        inputs = make_recordings(d / "recordings", n, seconds)
        data_s = sum(read_info(p).duration_s or 0.0 for p in inputs)
        size_mb = sum(p.stat().st_size for p in inputs) / 1e6
        print(f"{n} recordings of {data_s / n:.2f} s each ({size_mb / n:.2f} MB), simulated in "
              f"{time.perf_counter() - t0:.0f} s; {usable_cores()} usable cores, load average "
              f"{os.getloadavg()[0]:.1f} before")

        warm_worker()  # this process: the kernels loaded, as on a batch worker
        (d / "alone").mkdir()
        alone, alone_cpu = [], []
        for p in inputs:
            t, c = time.perf_counter(), time.process_time()
            process_file(p, d / "alone" / p.name, encoder=encoder)
            alone.append(time.perf_counter() - t)
            alone_cpu.append(time.process_time() - c)
        alone_s = sum(alone)

        rounds: dict[int, list] = {w: [] for w in counts}
        plain: dict[int, list] = {w: [] for w in counts}
        for _ in range(args.repeat):
            for w in counts:
                plain[w].append(plain_processes(inputs, encoder, d / f"plain{w}", w))
                rounds[w].append(batch_on_cluster(inputs, d / "out", encoder, w))
        print(f"load average {os.getloadavg()[0]:.1f} after")

    print(f"in this process, no Dask: {alone_s:.2f} s, {1e3 * alone_s / n:.0f} ms a recording "
          f"(median {1e3 * statistics.median(alone):.0f} ms) in process_file, CPU {1e3 * sum(alone_cpu) / n:.0f} ms")
    print(f"{'workers':>7} {'cold wall':>10} {'start-up':>9} {'warm wall':>10} {'task_s':>9} {'in task':>8} "
          f"{'overhead cold':>14} {'overhead warm':>14}")
    figures = {}
    for w, runs in rounds.items():
        cold_s = statistics.median(r[0] for r in runs)
        warm_s = statistics.median(r[2] for r in runs)
        task = statistics.median(statistics.mean(r[3].task_s.values()) for r in runs)
        over_cold = statistics.median(overhead_s(r[0], w, r[1]) for r in runs)
        over_warm = statistics.median(overhead_s(r[2], w, r[3]) for r in runs)
        startup = statistics.median(r[1].startup_s for r in runs)
        figures[w] = (cold_s, warm_s, over_cold, over_warm)
        print(f"{w:>7} {cold_s:>9.2f}s {startup:>8.2f}s {warm_s:>9.2f}s {1e3 * task:>7.0f}ms "
              f"{1e3 * (task - alone_s / n):>6.0f}ms {1e3 * over_cold:>12.0f}ms {1e3 * over_warm:>12.0f}ms")
    print("  task_s: a recording's time in the worker (processing, SHA-256, table partition, manifest); in task: "
          "of it beyond process_file alone;\n  start-up: the cold batch's cluster start and warm-up (its startup_s); "
          "overhead: (wall x workers - sum task_s) / recordings (one worker: wall / recordings - task_s); cold: "
          "start-up included")
    for w, runs in rounds.items():
        cpu = statistics.median(r[4] for r in runs) / n
        print(f"  {w} workers, warm: the workers' CPU time {1e3 * cpu:.0f} ms a recording, "
              f"{1e3 * (cpu - sum(alone_cpu) / n):+.0f} ms beyond process_file's in this process (the batch's own "
              "work and Dask's, whatever the machine's load)")
    first, last = counts[0], counts[-1]
    if last != first:
        warm_up = statistics.median(a[2] / b[2] for a, b in zip(rounds[first], rounds[last]))
        cold_up = statistics.median(a[0] / b[0] for a, b in zip(rounds[first], rounds[last]))
        plain_up = statistics.median(a / b for a, b in zip(plain[first], plain[last]))
        print(f"speed-up {last} workers over {first}: {warm_up:.2f}x warm, {cold_up:.2f}x cold (start-up included); "
              f"{last} plain processes over {first}, no Dask, in the same rounds: {plain_up:.2f}x "
              "(what the cores give now)")
        if (first, last) == (1, 2):
            print(f"acceptance (>= {MIN_SPEEDUP}x with 2 workers, warm):", "met" if warm_up >= MIN_SPEEDUP else
                  "NOT met")
    if 2 in figures and args.many:
        print(f"acceptance (overhead < {MAX_OVERHEAD_S} s a recording, 2 workers, cold):",
              "met" if figures[2][2] < MAX_OVERHEAD_S else "NOT met")


if __name__ == "__main__":
    main()
