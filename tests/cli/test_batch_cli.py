"""`crankpress batch` at the front door: its patterns, the errors that say what to do, and a parser that
does not import dask (every command's start-up is measured)."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from helpers.machine import load_factor

from crankpress.cli import main
from crankpress.cli.batch import expand_inputs


def _touch(path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(b"x")
    return path


def test_patterns_expand_recursively_once_each_and_leave_out_the_output_folder(tmp_path):
    a = _touch(tmp_path / "runs" / "a.mcap")
    b = _touch(tmp_path / "runs" / "week1" / "day2" / "b.mcap")
    _touch(tmp_path / "runs" / "notes.txt")
    _touch(tmp_path / "runs" / "results" / "derived" / "a_processed.mcap")  # an earlier batch's output
    got = expand_inputs([f"{tmp_path}/runs/**/*.mcap", str(a)], tmp_path / "runs" / "results")
    assert got == [a, b]


@pytest.mark.parametrize("make, argv, says", [
    (lambda d: None, ["{d}/none/**/*.mcap", "--out", "{d}/out"], "no recording matches the pattern"),
    (lambda d: _touch(d / "r.mcap") and _touch(d / "out"), ["{d}/r.mcap", "--out", "{d}/out"], "--out {d}/out: a file"),
    (lambda d: (d / "runs").mkdir(), ["{d}/runs", "--out", "{d}/out"], "a folder; give the recordings in it"),
    (lambda d: _touch(d / "r.mcap"), ["{d}/r.mcap", "--out", "{d}/out", "--scheduler", "local:0"],
     "--scheduler local:0: not a scheduler"),
    (lambda d: _touch(d / "r.mcap"), ["{d}/r.mcap", "--out", "{d}/out", "--jobs", "2", "--scheduler", "tcp://h:8786"],
     "--jobs 2: the workers of a cluster on this machine, and --scheduler tcp://h:8786 says where else they are"),
])
def test_errors_name_the_option_and_say_what_to_do(tmp_path, capsys, make, argv, says):
    make(tmp_path)
    assert main(["batch", *(a.format(d=tmp_path) for a in argv)]) == 2
    err = capsys.readouterr().err
    assert says.format(d=tmp_path) in err and len(err.strip().splitlines()) == 1


@pytest.mark.slow
def test_a_scheduler_that_does_not_answer_is_named(tmp_path, capsys):
    with socket.socket() as s:  # a port nothing listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    _touch(tmp_path / "r.mcap")
    assert main(["batch", str(tmp_path / "r.mcap"), "--out", str(tmp_path / "out"),
                 "--scheduler", f"tcp://127.0.0.1:{port}"]) == 2
    err = capsys.readouterr().err
    assert f"--scheduler tcp://127.0.0.1:{port}: no scheduler answered within" in err and "dask scheduler" in err


def test_the_parser_does_not_import_dask():
    heavy = "('dask', 'distributed', 'pyarrow', 'pandas', 'numpy', 'scipy', 'numba')"
    code = ("import sys; from crankpress.cli import build_parser; build_parser('batch'); "
            f"print(sorted(m for m in {heavy} if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


@pytest.fixture
def read_only_folder(tmp_path):
    """An existing folder nobody may write into: mode 0o555, and (for root, whom modes do not stop) a
    read-only bind mount of it; skipped where neither can be had."""
    folder = tmp_path / "results"
    folder.mkdir()
    folder.chmod(0o555)
    mounted = False
    if os.access(folder, os.W_OK):  # root
        res = subprocess.run(["mount", "--bind", "-o", "ro", str(folder), str(folder)], capture_output=True)
        mounted = res.returncode == 0
        if not mounted:
            folder.chmod(0o755)
            pytest.skip("running as root without a read-only mount: no folder here refuses a write")
    try:
        yield folder
    finally:
        if mounted:
            subprocess.run(["umount", str(folder)], check=True)
        folder.chmod(0o755)


def test_a_read_only_out_folder_is_refused_before_the_cluster_starts(tmp_path, read_only_folder, capsys):
    """Before: the cluster started, every recording failed with "OSError: [Errno 30] Read-only file system:
    '.../derived'", and the batch ended in an error naming a temporary file (`.failures.parquet.<token>.partial`)
    without its summary. Now: one error naming --out, before any worker starts."""
    from crankpress.acquire.capture import record
    from crankpress.acquire.sim.testbed import SimTestBed

    src = tmp_path / "runs" / "p 1500 ü.mcap"
    src.parent.mkdir()
    record(SimTestBed(speed_rpm=1500, load_nm=12, cycles=3, seed=2), src, progress=False)
    started = time.perf_counter()
    assert main(["batch", str(src), "--out", str(read_only_folder), "--scheduler", "local:1", "-q"]) == 2
    elapsed_s = time.perf_counter() - started
    captured = capsys.readouterr()
    err = captured.err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"error: --out {read_only_folder}: cannot write into this folder"), err
    assert "give a folder you can write to" in err[0] and ".partial" not in err[0]
    assert "failed:" not in captured.out
    assert sorted(p.name for p in read_only_folder.iterdir()) == []
    assert elapsed_s < 5.0 * load_factor()  # no cluster was started (it takes 5-20 s here)


@pytest.mark.slow
def test_jobs_is_a_local_cluster_of_that_many_workers_and_a_warning_names_its_recordings(tmp_path, capsys):
    """`batch --jobs 2`, as `study --jobs`: the same as --scheduler local:2 (it had been an unrecognised argument).
    A warning of some of the recordings names them by their `recording` key, the first 3 and how many more (it
    had said "4 of 6 recordings: warning: ..." without which); one of every recording names none."""
    from crankpress.acquire.capture import record
    from crankpress.acquire.sim.teeth_source import SimTeethSource
    from crankpress.acquire.sim.testbed import SimTestBed

    for i, rpm in enumerate((1200, 2400)):
        record(SimTestBed(speed_rpm=rpm, load_nm=10, cycles=4, seed=i), tmp_path / "runs" / f"r{rpm}.mcap",
               progress=False)
    for i, rpm in enumerate((1500, 2000, 2500, 3000)):
        record(SimTeethSource(SimTestBed(speed_rpm=rpm, load_nm=15, cycles=4, seed=i)),
               tmp_path / "runs" / f"t{rpm}.mcap", progress=False)
    assert main(["batch", f"{tmp_path}/runs/*.mcap", "--out", str(tmp_path / "out"), "--jobs", "2", "-q"]) == 0
    out = capsys.readouterr().out
    assert "batch of 6 recordings on 2 workers (local:2)" in out and "processed 6" in out, out
    assert sorted(p.parent.name for p in (tmp_path / "out" / "cycles").glob("*/part-0.parquet")) == \
        [f"recording={k}" for k in ("r1200", "r2400", "t1500", "t2000", "t2500", "t3000")]
    said = " ".join(out.split())  # the summary's lines wrapped
    assert "4 of 6 recordings (t1500, t2000, t2500 and 1 more): warning: no --tooth-calibration" in said, out
