"""What a user waits for at the command line: each command timed as a process, beside same-run baselines.

Records a 5 s test point (42 cycles at 1000 rpm 10 Nm) and the nominal 48 s one (400 cycles)
with ``crankpress record`` into a temporary folder, writes a TDMS export of the 5 s one
(tests/helpers/tdms.py; npTDMS, the ``tdms`` extra) and trains a small model on it (untimed),
then times, as separate processes, round-robin, the median of ``--repeat`` runs of

* the baselines of the same run: ``python -c pass``, ``python -c "import numpy"`` and a plain
  script that decompresses every zstd chunk of each recording with ``zstandard``
  (:data:`ZSTD_SCRIPT`: what reading the file costs at the least);
* ``crankpress --version``, ``crankpress --help`` and ``crankpress COMMAND --help`` for every
  command (``COMMAND_MODULES``; not with ``--quick``);
* ``info`` of the 5 s recording, ``process`` of the 5 s and the 48 s one, ``import`` of the
  TDMS export and ``predict`` of the 5 s one with the small model; warm: every command runs
  once untimed first, so that the numba kernels are compiled and cached and Python's bytecode
  is written, as after ``make``.

Each row shows the wall time, the CPU time of the process (user + system, from
``getrusage(RUSAGE_CHILDREN)``: less disturbed by other work on the machine than the wall
time), the ratios to ``python -c pass`` and to ``import numpy``, and the import budget of one
extra run under ``python -X importtime`` (self time per top-level package, the largest first).

The first-run row: with an empty ``NUMBA_CACHE_DIR``, ``PYTHONPYCACHEPREFIX`` and
``CRANKPRESS_CACHE_DIR`` (a fresh clone's state: kernels, bytecode, filter designs),
``crankpress warm`` (what ``make`` runs), then the first and the second ``process`` of the 5 s
recording; the first/second ratio of wall and CPU time against the target, and any compile
notice the first run printed (there should be none).

Targets, printed with met / NOT met: ``--version`` and ``--help`` <= 0.3 s, ``process`` of the
48 s recording <= 1.5 s wall, the first run within 1.5x the second.

    python bench/bench_cli.py [--repeat 5] [--quick] [--top 4]

``--quick`` (about a minute): 3 runs, no per-command ``--help`` rows and no first-run row
(its ``warm`` with an empty cache takes 1.5-3 min on 2 cores).
"""

from __future__ import annotations

import argparse
import collections
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from crankpress.cli import COMMAND_MODULES

#: Wall-time targets, s (label of the row -> target).
TARGETS_S = {"crankpress --version": 0.3, "crankpress --help": 0.3, "crankpress process (48 s)": 1.5}

#: The first run after ``make`` within this factor of the second (wall and CPU time).
FIRST_RUN_TARGET = 1.5

#: The recordings: label -> (file name, cycles at 1000 rpm: 42 = 5.0 s, 400 = 48 s).
RECORDINGS = {"5 s": ("short.mcap", 42), "48 s": ("long.mcap", 400)}

#: A plain script that decompresses every zstd chunk of the MCAP file ``argv[1]`` with ``zstandard``,
#: walking the records by hand (opcode, length; a chunk's uncompressed size at 16, its compression
#: string at 28, then its records); prints the chunk count and the bytes decompressed.
ZSTD_SCRIPT = """
import struct, sys, zstandard
data = open(sys.argv[1], "rb").read()
dctx, pos, chunks, out = zstandard.ZstdDecompressor(), 8, 0, 0
while pos + 9 <= len(data):
    op, length = data[pos], struct.unpack_from("<Q", data, pos + 1)[0]
    body = pos + 9
    if op == 0x06:
        size = struct.unpack_from("<Q", data, body + 16)[0]
        name_len = struct.unpack_from("<I", data, body + 28)[0]
        at = body + 32 + name_len
        records_len = struct.unpack_from("<Q", data, at)[0]
        records = data[at + 8:at + 8 + records_len]
        assert data[body + 32:at] == b"zstd", data[body + 32:at]
        out += len(dctx.decompress(records, max_output_size=size))
        chunks += 1
    pos = body + length
print(chunks, out)
"""


@dataclass
class Run:
    """One timed process: wall and CPU time (user + system), s, and its standard error."""

    wall_s: float
    cpu_s: float
    stderr: str


def environment() -> dict[str, str]:
    """The environment of the timed runs: Python writes and reads bytecode caches (an installed
    package has them; PYTHONDONTWRITEBYTECODE would have every run compile the sources again)."""
    env = dict(os.environ)
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    env.pop("PYTHONPYCACHEPREFIX", None)
    env["COLUMNS"] = "100"
    return env


def crankpress_command() -> list[str]:
    """The ``crankpress`` console script beside this interpreter, else ``python -m crankpress``."""
    script = Path(sys.executable).with_name("crankpress")
    return [str(script)] if script.exists() else [sys.executable, "-m", "crankpress"]


def timed(argv: list[str], env: dict[str, str], cwd: Path) -> Run:
    """Wall and CPU time of one run of ``argv`` (its output discarded; a failure stops the benchmark)."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    done = subprocess.run(argv, env=env, cwd=cwd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    elapsed = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if done.returncode != 0:
        raise SystemExit(f"bench_cli: {' '.join(argv)} failed ({done.returncode}): {done.stderr.strip()[-400:]}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return Run(elapsed, cpu, done.stderr)


def import_budget_ms(argv: list[str], env: dict[str, str], cwd: Path) -> dict[str, float]:
    """Self import time per top-level package of one run of ``argv`` (a crankpress command line
    or ``python -c ...``), ms, from ``python -X importtime``."""
    python_args = argv[1:] if argv[0] == sys.executable else ["-m", "crankpress", *argv[len(crankpress_command()):]]
    done = subprocess.run([sys.executable, "-X", "importtime", *python_args], env=env, cwd=cwd,
                          stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    budget: collections.Counter[str] = collections.Counter()
    for line in done.stderr.splitlines():
        if not line.startswith("import time:") or "self [us]" in line:
            continue
        self_us, _cumulative, name = line[len("import time:"):].split("|")
        budget[name.strip().split(".")[0]] += int(self_us) / 1000.0
    return dict(budget.most_common())


def compile_notices(stderr: str) -> list[str]:
    """The compile notices (``note: compiling ...``, core/progress.py) a run printed."""
    return [line.strip() for line in stderr.splitlines() if line.strip().startswith("note: compiling")]


def verdict(value: float, target: float) -> str:
    return "met" if value <= target else "NOT met"


def prepare(cp: list[str], env: dict[str, str], work: Path) -> None:
    """The inputs in ``work``: both recordings, the 5 s one processed, a small model trained on it
    and its TDMS export with the import mapping (tests/helpers/tdms.py)."""
    for name, cycles in RECORDINGS.values():
        timed([*cp, "record", "--rpm", "1000", "--load", "10", "--cycles", str(cycles), "-o", name, "-q"], env, work)
    timed([*cp, "process", "short.mcap", "-o", "short_p.mcap", "-q"], env, work)
    timed([*cp, "train", "short_p.mcap", "-o", "model", "--epochs", "2", "--train-cycles", "20",
           "--val-cycles", "5", "--gap", "0", "-q"], env, work)
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    from helpers.tdms import MAP, _write_tdms

    from crankpress.recording.reader import open_recording

    _write_tdms(work / "short.tdms", open_recording(work / "short.mcap"))
    (work / "short_tdms.toml").write_text(MAP)


def first_run(cp: list[str], env: dict[str, str], work: Path) -> tuple[Run, Run, Run]:
    """``warm``, then the first and the second ``process`` of the 5 s recording, with an empty
    numba cache, bytecode cache and filter-design cache (``NUMBA_CACHE_DIR``, ``PYTHONPYCACHEPREFIX``,
    ``CRANKPRESS_CACHE_DIR``)."""
    fresh = env | {"NUMBA_CACHE_DIR": str(work / "first-run" / "numba"),
                   "PYTHONPYCACHEPREFIX": str(work / "first-run" / "pyc"),
                   "CRANKPRESS_CACHE_DIR": str(work / "first-run" / "designs")}
    warm = timed([*cp, "warm", "-q"], fresh, work)
    process = [*cp, "process", "short.mcap", "-o", "first_run.mcap", "--overwrite", "-q"]
    return warm, timed(process, fresh, work), timed(process, fresh, work)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=None, help="timed runs per command (median; default 5, 3 --quick)")
    ap.add_argument("--quick", action="store_true",
                    help="3 runs, no per-command --help rows and no first-run row (about a minute)")
    ap.add_argument("--top", type=int, default=4, help="packages shown in each import budget (default 4)")
    args = ap.parse_args(argv)
    repeat = args.repeat if args.repeat is not None else 3 if args.quick else 5
    if repeat < 1:
        ap.error("--repeat must be at least 1")
    env, cp = environment(), crankpress_command()
    work = Path(tempfile.mkdtemp(prefix="bench_cli_"))
    try:
        prepare(cp, env, work)
        python = sys.executable
        rows: dict[str, list[str]] = {"python -c pass": [python, "-c", "pass"],
                                      "python -c 'import numpy'": [python, "-c", "import numpy"]}
        rows |= {f"zstd chunks ({label}, script)": [python, "-c", ZSTD_SCRIPT, name]
                 for label, (name, _) in RECORDINGS.items()}
        rows |= {"crankpress --version": [*cp, "--version"], "crankpress --help": [*cp, "--help"]}
        if not args.quick:
            rows |= {f"crankpress {c} --help": [*cp, c, "--help"] for c in COMMAND_MODULES}
        rows["crankpress info (5 s)"] = [*cp, "info", "short.mcap"]
        for label, (name, _) in RECORDINGS.items():
            rows[f"crankpress process ({label})"] = [*cp, "process", name, "-o", f"out_{name}", "--overwrite", "-q"]
        rows["crankpress import (TDMS, 5 s)"] = [*cp, "import", "short.tdms", "--map", "short_tdms.toml",
                                                 "-o", "imported.mcap", "--overwrite", "-q"]
        rows["crankpress predict (5 s)"] = [*cp, "predict", "--model", "model.json", "short_p.mcap",
                                            "-o", "pred.mcap", "--overwrite", "-q"]
        for command in rows.values():  # warm: bytecode written, kernels compiled and cached
            timed(command, env, work)
        runs: dict[str, list[Run]] = {label: [] for label in rows}
        load_before = os.getloadavg()[0]
        for _ in range(repeat):  # round-robin, so that a busy moment of the machine spreads over all rows
            for label, command in rows.items():
                runs[label].append(timed(command, env, work))
        wall = {label: statistics.median(r.wall_s for r in rs) for label, rs in runs.items()}
        cpu = {label: statistics.median(r.cpu_s for r in rs) for label, rs in runs.items()}
        base_pass, base_numpy = wall["python -c pass"], wall["python -c 'import numpy'"]
        print(f"{len(os.sched_getaffinity(0))} cores, load average {load_before:.2f} before, "
              f"{os.getloadavg()[0]:.2f} after; median of {repeat} runs, warm; import budget: self time per "
              f"top-level package, ms (python -X importtime)")
        print(f"{'command':<34} {'wall s':>7} {'range s':>13} {'cpu s':>6} {'/pass':>6} {'/numpy':>6}  import budget")
        for label, command in rows.items():
            budget = import_budget_ms(command, env, work)
            parts = ", ".join(f"{k} {v:.0f}" for k, v in list(budget.items())[:args.top])
            walls = [r.wall_s for r in runs[label]]
            print(f"{label:<34} {wall[label]:7.3f} {min(walls):6.3f}-{max(walls):.3f} {cpu[label]:6.3f} "
                  f"{wall[label] / base_pass:6.1f} {wall[label] / base_numpy:6.2f}  "
                  f"{sum(budget.values()):5.0f} ms: {parts}")
        for label, target in TARGETS_S.items():
            if label in wall:
                print(f"target {label} <= {target:g} s: {wall[label]:.3f} s, {verdict(wall[label], target)}")
        if args.quick:
            print("first run after make: not measured with --quick")
            return 0
        load_before = os.getloadavg()[0]
        warm, first, second = first_run(cp, env, work)
        notices = compile_notices(first.stderr)
        print(f"first run after make (empty NUMBA_CACHE_DIR, PYTHONPYCACHEPREFIX, CRANKPRESS_CACHE_DIR; "
              f"load average {load_before:.2f} before, {os.getloadavg()[0]:.2f} after): "
              f"crankpress warm {warm.wall_s:.1f} s "
              f"(cpu {warm.cpu_s:.1f} s), then process (5 s) first {first.wall_s:.3f} s (cpu {first.cpu_s:.3f}), "
              f"second {second.wall_s:.3f} s (cpu {second.cpu_s:.3f}); compile notices in the first run: "
              f"{'; '.join(notices) if notices else 'none'}")
        ratio_wall, ratio_cpu = first.wall_s / second.wall_s, first.cpu_s / second.cpu_s
        print(f"target first run <= {FIRST_RUN_TARGET:g}x the second: wall {ratio_wall:.2f}x, cpu {ratio_cpu:.2f}x, "
              f"{verdict(ratio_wall, FIRST_RUN_TARGET)} (on the wall time)")
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
