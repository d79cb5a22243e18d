"""`crankpress batch` at the front door: its patterns, the errors that say what to do, and a parser that
does not import dask (every command's start-up is measured)."""

from __future__ import annotations

import socket
import subprocess
import sys
from pathlib import Path

import pytest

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
