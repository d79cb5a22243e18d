"""Feedback on long work: the bar's rule (stderr, a terminal, -q), the first line, the compile
notice, `crankpress warm`, and real-time factors that never read "0x"."""

import argparse
import fcntl
import io
import os
import pty
import re
import selectors
import struct
import subprocess
import sys
import termios
import time
from pathlib import Path

import pytest
from helpers.machine import load_factor

from crankpress import wording
from crankpress.cli import COMMAND_MODULES, build_parser, command_named
from crankpress.process.offline import ProcessSummary, format_summary
from crankpress.progress import bar, bar_shown, compile_notice, track_data

CRANKPRESS = [sys.executable, "-m", "crankpress"]
#: The commands that can take more than a few seconds: each has -q/--quiet.
LONG_COMMANDS = ("import", "record", "process", "calibrate", "tdc", "train", "evaluate", "predict", "view",
                 "warm", "demo", "study")


def _subparsers(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(sub.choices)


def test_bar_is_shown_on_a_terminal_only_and_not_with_quiet():
    main_fd, tty_fd = pty.openpty()
    with os.fdopen(tty_fd, "w") as tty:
        assert bar_shown(False, tty) is True
        assert bar_shown(True, tty) is False
    os.close(main_fd)
    assert bar_shown(False, io.StringIO()) is False
    closed = io.StringIO()
    closed.close()
    assert bar_shown(False, closed) is False


def _read_all(fd: int) -> str:
    """Everything written to the terminal whose main end is ``fd`` so far."""
    sel = selectors.DefaultSelector()
    sel.register(fd, selectors.EVENT_READ)
    data = b""
    while sel.select(timeout=0.5):
        data += os.read(fd, 65536)
    return data.decode()


def test_bar_draws_into_a_terminal_and_nothing_into_a_pipe():
    main_fd, tty_fd = pty.openpty()
    fcntl.ioctl(tty_fd, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 100, 0, 0))
    with os.fdopen(tty_fd, "w") as tty:
        with bar(7.2, "processing x.mcap", stream=tty) as b:
            b.update(3.6)
        tty.flush()
        drawn = _read_all(main_fd)
    os.close(main_fd)
    assert "processing x.mcap:  50%|" in drawn and "3.6/7.2 s" in drawn
    piped = io.StringIO()
    with bar(7.2, "processing x.mcap", stream=piped) as b:
        b.update(3.6)
    assert piped.getvalue() == ""


def test_track_data_follows_the_seconds_of_data_and_ends_at_the_total():
    class Block:
        def __init__(self, t):
            self.time_s = t

    seen = []

    class Recorder:
        n, total = 0.0, 2.0

        def update(self, step):
            self.n += step
            seen.append(round(self.n, 1))

    blocks = [Block(t) for t in (0.05, 0.5, 1.0, 1.5)]
    assert list(track_data(blocks, Recorder(), every_s=0.5)) == blocks
    assert seen == [0.5, 1.0, 1.5, 2.0]


def test_every_long_command_takes_the_same_quiet_option():
    commands = _subparsers(build_parser())
    for name in LONG_COMMANDS:
        flags = {s for a in commands[name]._actions for s in a.option_strings if a.dest == "quiet"}
        assert flags == {"-q", "--quiet"}, name


def test_the_command_modules_register_every_command_with_the_same_options():
    full = _subparsers(build_parser())
    assert set(full) == set(COMMAND_MODULES)
    for name, command in full.items():
        alone = _subparsers(build_parser(name))[name]
        assert [a.option_strings for a in alone._actions] == [a.option_strings for a in command._actions], name
    assert command_named(["--debug", "process", "x.mcap"]) == "process"
    assert command_named(["-h", "process"]) is None  # the full help
    assert command_named(["procss"]) is None  # argparse names the choices


def test_a_real_time_factor_never_reads_0x():
    for data_s, wall_s in ((7.2, 26.3), (0.053, 40.0), (114.3, 0.0), (2.85, 0.4)):
        line = format_summary(ProcessSummary(path=Path("nowhere.mcap"), data_s=data_s, wall_s=wall_s)).splitlines()[1]
        factor = re.search(r"\((\S+) real time\)", line).group(1)
        assert not re.fullmatch(r"0(\.0*)?x", factor), line
        assert not re.search(r"(?<![\d.])0\.0 s", line), line
    line = format_summary(ProcessSummary(path=Path("nowhere.mcap"), data_s=7.2, wall_s=26.3)).splitlines()[1]
    assert line == "  7.20 s of data in 26.3 s (0.27x real time)"
    line = format_summary(ProcessSummary(path=Path("nowhere.mcap"), data_s=114.3, wall_s=0.0)).splitlines()[1]
    assert line == "  114 s of data in 0 s (- real time)"


def test_compile_notice_says_the_stage_and_an_estimate_in_one_line():
    from crankpress.progress import COMPILE_S
    from crankpress.wording import MAX_LINE_CHARS

    assert compile_notice("process").startswith("note: compiling the processing kernels once, about 60 s ")
    for stage in COMPILE_S:
        assert "crankpress warm" in compile_notice(stage) and len(compile_notice(stage)) <= MAX_LINE_CHARS


def _run_timed(argv, env, cwd, stderr_tty=False):
    """Run ``crankpress argv``: (seconds to the first line on stdout or stderr, stdout, stderr, status)."""
    tty = pty.openpty() if stderr_tty else None
    if tty:  # a terminal of 24 lines of 100 columns (a fresh pty has 0 x 0, where tqdm hides every bar)
        fcntl.ioctl(tty[1], termios.TIOCSWINSZ, struct.pack("HHHH", 24, 100, 0, 0))
    p = subprocess.Popen(CRANKPRESS + argv, stdout=subprocess.PIPE, stderr=tty[1] if tty else subprocess.PIPE,
                         env=env, cwd=cwd)
    t0 = time.perf_counter()
    streams = {p.stdout.fileno(): b""}
    err_fd = tty[0] if tty else p.stderr.fileno()
    streams[err_fd] = b""
    if tty:
        os.close(tty[1])
    sel = selectors.DefaultSelector()
    for fd in streams:
        sel.register(fd, selectors.EVENT_READ)
    first = None
    while sel.get_map():
        for key, _ in sel.select(timeout=600):
            try:
                data = os.read(key.fd, 65536)
            except OSError:  # the pty's other end closed
                data = b""
            if not data:
                sel.unregister(key.fd)
                continue
            streams[key.fd] += data
            if first is None and b"\n" in streams[key.fd].replace(b"\r", b"\n"):
                first = time.perf_counter() - t0
    status = p.wait()
    if tty:
        os.close(tty[0])
    return first, streams[p.stdout.fileno()].decode(), streams[err_fd].decode(), status


@pytest.fixture(scope="module")
def raw_files(tmp_path_factory):
    from tests.helpers.cli import processed_run

    return processed_run(tmp_path_factory.mktemp("progress"), cycles=30, seed=3, output="run_p.mcap")


@pytest.mark.slow
def test_record_draws_its_bar_on_a_terminal_stderr_only_and_not_with_quiet(tmp_path):
    env = dict(os.environ)
    argv = ["record", "--rpm", "1500", "--load", "20", "--cycles", "12", "-o", str(tmp_path / "a.mcap")]
    _, out, err, status = _run_timed(argv, env, tmp_path, stderr_tty=True)
    assert status == 0, err
    assert re.search(r"recording a\.mcap: +\d+%\|", err), err
    assert "%|" not in out
    assert re.search(r"wall clock = \S+x real time", out) and not re.search(r"\b0x real time|0\.0 s wall", out)
    _, out, err, status = _run_timed([*argv, "--overwrite", "-q"], env, tmp_path, stderr_tty=True)
    assert status == 0 and "%|" not in err and "%|" not in out, err


@pytest.mark.slow
def test_first_line_within_2_s_and_the_compile_notice_exactly_when_the_cache_is_cold(tmp_path, raw_files):
    """An empty NUMBA_CACHE_DIR: `process` says what it does within 2 s and that it compiles; the
    second run compiles nothing and says nothing of it; after `warm`, neither does `train`, and `warm`
    has filled an empty design cache with the filter designs `process` uses."""
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "numba-cache"),
           "CRANKPRESS_CACHE_DIR": str(tmp_path / "first-cache")}
    argv = ["process", str(raw_files / "run.mcap"), "--encoder", str(raw_files / "enc.json"),
            "-o", str(tmp_path / "p.mcap")]
    first, out, err, status = _run_timed(argv, env, tmp_path)
    assert status == 0, err
    said = f"processing {raw_files / 'run.mcap'} into {tmp_path / 'p.mcap'}"  # wrapped when long
    assert out.splitlines()[0] == wording.fit(said).splitlines()[0] and " ".join(out.split()).startswith(said)
    assert first < 2.0 * load_factor(), f"first line after {first:.2f} s"
    assert err.count("note: compiling the processing kernels once") == 1, err
    first, out, err, status = _run_timed([*argv, "--overwrite"], env, tmp_path)
    assert status == 0 and "compiling" not in err, err
    assert first < 2.0 * load_factor(), f"first line after {first:.2f} s (cache warm)"
    env["CRANKPRESS_CACHE_DIR"] = str(tmp_path / "warm-cache")
    _, out, err, status = _run_timed(["warm"], env, tmp_path)
    assert status == 0, err
    assert re.search(r"^warm: done in \S+ (s|min)", out, re.M), out
    assert {p.name.split("-")[0] for p in (tmp_path / "warm-cache" / "designs").iterdir()} == {
        "order_filter_sos", "order_filter_constants", "grid_fir"}
    train = ["train", str(tmp_path / "p.mcap"), "-o", str(tmp_path / "m"), "--epochs", "2", "--train-cycles", "10",
             "--val-cycles", "5", "--gap", "0", "--no-baselines"]
    _, out, err, status = _run_timed(train, env, tmp_path)
    assert status == 0, err
    assert "compiling" not in err, err
    _, out, err, status = _run_timed([*argv, "--overwrite"], env, tmp_path)
    assert status == 0 and "compiling" not in err, err
