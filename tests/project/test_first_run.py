"""What `make` does ahead of the first run: the Makefile's stamps (install, then bytecode and
``crankpress warm``, again when a kernel's module changes), and bench/bench_cli.py's zstd baseline."""

from __future__ import annotations

import ast
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

pytestmark = pytest.mark.skipif(shutil.which("make") is None, reason="needs GNU make")


def _tree(tmp_path: Path) -> Path:
    """A checkout's stand-in: the Makefile, the files its install depends on, a kernel module."""
    (tmp_path / "process").mkdir()
    (tmp_path / ".venv").mkdir()
    shutil.copy(ROOT / "Makefile", tmp_path / "Makefile")
    for name in ("pyproject.toml", "requirements.lock", "process/pressure.py"):
        (tmp_path / name).write_text("")
    return tmp_path


def _touch(path: Path, t_s: float) -> None:
    path.touch()
    os.utime(path, (t_s, t_s))


def _planned(tree: Path) -> str:
    """The commands ``make`` (the default goal) would run, not run (``make -n``)."""
    done = subprocess.run(["make", "-n", "--no-print-directory", "-C", str(tree)],
                          capture_output=True, text=True, check=True)
    return done.stdout


def test_make_runs_warm_again_when_a_kernel_module_changed(tmp_path):
    tree = _tree(tmp_path)
    now = time.time()
    for name in ("pyproject.toml", "requirements.lock", "process/pressure.py"):
        _touch(tree / name, now - 100)
    _touch(tree / ".venv/.pip-stamp", now - 50)
    _touch(tree / ".venv/.installed-stamp", now - 40)
    assert "crankpress warm" not in _planned(tree)  # everything up to date
    _touch(tree / "process/pressure.py", now - 10)  # a `git pull` changed a kernel's module
    planned = _planned(tree)
    assert "crankpress warm" in planned and "compileall" in planned
    assert "pip install" not in planned  # warm again, without reinstalling


def test_make_keeps_a_checkout_installed_by_the_older_makefile(tmp_path):
    tree = _tree(tmp_path)  # installed and warmed before the install had a stamp of its own
    now = time.time()
    for name in ("pyproject.toml", "requirements.lock", "process/pressure.py"):
        _touch(tree / name, now - 100)
    _touch(tree / ".venv/.installed-stamp", now - 40)
    assert "is up to date" in _planned(tree)  # neither reinstalled nor warmed again
    _touch(tree / "requirements.lock", now - 10)  # the pins changed since: reinstalled, then warmed
    planned = _planned(tree)
    assert "pip install" in planned and "crankpress warm" in planned


def test_make_installs_then_writes_bytecode_and_warms_once(tmp_path):
    tree = _tree(tmp_path)  # a fresh clone: no stamps
    planned = _planned(tree).splitlines()
    install = next(i for i, line in enumerate(planned) if "pip install" in line)
    warm = [i for i, line in enumerate(planned) if line.endswith("crankpress warm")]
    compiled = next(i for i, line in enumerate(planned) if "compileall" in line)
    assert len(warm) == 1 and install < compiled < warm[0]


def _zstd_script() -> str:
    module = ast.parse((ROOT / "bench" / "bench_cli.py").read_text())
    for node in module.body:
        if isinstance(node, ast.Assign) and getattr(node.targets[0], "id", "") == "ZSTD_SCRIPT":
            return ast.literal_eval(node.value)
    raise AssertionError("bench/bench_cli.py has no ZSTD_SCRIPT")


def test_bench_cli_zstd_baseline_decompresses_every_chunk(tmp_path):
    """The baseline script walks the MCAP records by hand: its chunk count and decompressed bytes
    are those of the mcap library's reader."""
    from mcap.records import Chunk
    from mcap.stream_reader import StreamReader

    from crankpress.acquire.capture import record
    from crankpress.acquire.sim.testbed import SimTestBed

    path = tmp_path / "r.mcap"
    record(SimTestBed(cycles=12, seed=1), path, progress=False)  # 1.4 s: two chunks of at most 1 s
    done = subprocess.run([sys.executable, "-c", _zstd_script(), str(path)], capture_output=True, text=True, check=True)
    chunks, out = map(int, done.stdout.split())
    with path.open("rb") as f:
        sizes = [r.uncompressed_size for r in StreamReader(f, emit_chunks=True).records if isinstance(r, Chunk)]
    assert chunks == len(sizes) >= 1 and out == sum(sizes) > 0


def test_warm_steps_parse_and_the_one_cylinder_bed_is_one_cylinder(tmp_path):
    """Every step of ``crankpress warm`` is a command line its parser takes (a refused option would
    stop `make`), and the one-cylinder bed it records is one cylinder with one pressure channel."""
    from crankpress.acquire.sim.config import SimConfig
    from crankpress.cli import build_parser
    from crankpress.cli.warm import ONE_CYLINDER_TOML, warm_steps

    (tmp_path / "one.toml").write_text(ONE_CYLINDER_TOML)
    cfg = SimConfig.from_toml(tmp_path / "one.toml")
    assert cfg.engine.n_cylinders == 1 and tuple(cfg.adc.channels) == ("p_cyl1",)
    steps = warm_steps(tmp_path)
    for label, argv in steps:
        assert build_parser(argv[0]).parse_args(argv).command == argv[0], label
    pegging = {argv[argv.index("--pegging") + 1] for _, argv in steps if "--pegging" in argv}
    assert pegging == {"polytropic", "two_point"}


def test_warm_compiles_the_volts_variant_of_a_codes_kernel():
    """A kernel called with int16 ADC codes gets its float64 twin compiled (an import's volts),
    and the twin gives the same numbers."""
    import numba
    import numpy as np

    from crankpress.cli.warm import compile_volts_variants

    @numba.njit
    def scaled_sum(codes, gain):
        total = 0.0
        for i in range(codes.shape[0]):
            total += codes[i] * gain
        return total

    codes = np.arange(-5, 6, dtype=np.int16)
    assert scaled_sum(codes, 0.5) == 0.0
    assert compile_volts_variants([scaled_sum]) == 1
    dtypes = sorted(str(sig[0].dtype) for sig in scaled_sum.signatures)
    assert dtypes == ["float64", "int16"]
    volts = np.array([1.0, 2.0, 4.5])
    assert scaled_sum(volts, 2.0) == 15.0 and len(scaled_sum.signatures) == 2  # no third compilation


def test_warm_calls_the_edge_finders_of_a_sampled_signal_import():
    from crankpress.acquire.sampled_edges import _rising_crossings, _rising_crossings_auto
    from crankpress.cli.warm import warm_sampled_edges

    warm_sampled_edges()
    for kernel in (_rising_crossings, _rising_crossings_auto):
        assert [str(sig[0]) for sig in kernel.signatures] == ["array(float64, 1d, C)"]
