"""What a user waits for at the command line: each command timed as a process, with its import budget.

Records a 5 s test point (42 cycles at 1000 rpm 10 Nm) with ``crankpress record`` (with
``--long`` also the nominal 48 s one, 400 cycles) into a temporary folder, then times, as
separate processes, the median wall time of ``--repeat`` runs of

* the baseline of the same run: ``python -c pass`` and ``python -c "import numpy"``;
* ``crankpress --version``, ``crankpress --help`` and ``crankpress COMMAND --help`` for every
  command (``COMMAND_MODULES``);
* ``crankpress info`` of the 5 s recording and ``crankpress process`` of it (and of the 48 s
  one with ``--long``), warm: every command runs once untimed first, so that the numba kernels
  are compiled and cached and Python's bytecode is written, as after an install.

Each row shows the ratio to ``python -c pass`` and to ``import numpy``, and the import-time
budget of one extra run under ``python -X importtime``: the self time of every imported
module summed per top-level package (``crankpress``, ``numpy``, ``numba`` ...), the largest
first. Targets: ``--version`` and ``--help`` <= 0.3 s, ``process`` of the 48 s recording
<= 1.5 s.

    python bench/bench_cli.py [--repeat 5] [--long] [--top 4]
"""

from __future__ import annotations

import argparse
import collections
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from crankpress.cli import COMMAND_MODULES

#: Wall-time targets, s (label of the row -> target).
TARGETS_S = {"crankpress --version": 0.3, "crankpress --help": 0.3, "crankpress process (48 s)": 1.5}


def environment() -> dict[str, str]:
    """The environment of the timed runs: Python writes and reads bytecode caches (an installed
    package has them; PYTHONDONTWRITEBYTECODE would have every run compile the sources again)."""
    env = dict(os.environ)
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    env["COLUMNS"] = "100"
    return env


def crankpress_command() -> list[str]:
    """The ``crankpress`` console script beside this interpreter, else ``python -m crankpress``."""
    script = Path(sys.executable).with_name("crankpress")
    return [str(script)] if script.exists() else [sys.executable, "-m", "crankpress"]


def wall_s(argv: list[str], env: dict[str, str], cwd: Path) -> float:
    """Wall time of one run of ``argv``, s (its output discarded; a failure stops the benchmark)."""
    t0 = time.perf_counter()
    done = subprocess.run(argv, env=env, cwd=cwd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    elapsed = time.perf_counter() - t0
    if done.returncode != 0:
        raise SystemExit(f"bench_cli: {' '.join(argv)} failed ({done.returncode}): {done.stderr.strip()[-400:]}")
    return elapsed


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


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5, help="timed runs per command (median; default 5)")
    ap.add_argument("--long", action="store_true", help="also process the nominal 48 s recording (400 cycles)")
    ap.add_argument("--top", type=int, default=4, help="packages shown in each import budget (default 4)")
    args = ap.parse_args(argv)
    env, cp = environment(), crankpress_command()
    work = Path(tempfile.mkdtemp(prefix="bench_cli_"))
    try:
        recordings = {"5 s": ("short.mcap", 42)} | ({"48 s": ("long.mcap", 400)} if args.long else {})
        for name, cycles in recordings.values():
            subprocess.run([*cp, "record", "--rpm", "1000", "--load", "10", "--cycles", str(cycles), "-o", name, "-q"],
                           env=env, cwd=work, check=True, stdout=subprocess.DEVNULL)
        rows: dict[str, list[str]] = {"python -c pass": [sys.executable, "-c", "pass"],
                                      "python -c 'import numpy'": [sys.executable, "-c", "import numpy"],
                                      "crankpress --version": [*cp, "--version"],
                                      "crankpress --help": [*cp, "--help"]}
        rows |= {f"crankpress {c} --help": [*cp, c, "--help"] for c in COMMAND_MODULES}
        rows["crankpress info (5 s)"] = [*cp, "info", "short.mcap"]
        for label, (name, _cycles) in recordings.items():
            rows[f"crankpress process ({label})"] = [*cp, "process", name, "-o", f"out_{name}", "--overwrite", "-q"]
        for command in rows.values():  # warm: bytecode written, kernels compiled and cached
            wall_s(command, env, work)
        times: dict[str, list[float]] = {label: [] for label in rows}
        for _ in range(args.repeat):  # round-robin, so that a busy moment of the machine spreads over all rows
            for label, command in rows.items():
                times[label].append(wall_s(command, env, work))
        median = {label: statistics.median(ts) for label, ts in times.items()}
        base_pass, base_numpy = median["python -c pass"], median["python -c 'import numpy'"]
        print(f"{len(os.sched_getaffinity(0))} cores, load average {os.getloadavg()[0]:.2f}; median of "
              f"{args.repeat} runs, warm; import budget: self time per top-level package, ms (python -X importtime)")
        print(f"{'command':<34} {'wall s':>7} {'range s':>13} {'/pass':>6} {'/numpy':>6}  import budget")
        for label, command in rows.items():
            budget = import_budget_ms(command, env, work)
            total = sum(budget.values())
            parts = ", ".join(f"{k} {v:.0f}" for k, v in list(budget.items())[:args.top])
            print(f"{label:<34} {median[label]:7.3f} {min(times[label]):6.3f}-{max(times[label]):.3f} "
                  f"{median[label] / base_pass:6.1f} {median[label] / base_numpy:6.2f}  {total:5.0f} ms: {parts}")
        for label, target in TARGETS_S.items():
            if label in median:
                verdict = "met" if median[label] <= target else "NOT met"
                print(f"target {label} <= {target:g} s: {median[label]:.3f} s, {verdict}")
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
