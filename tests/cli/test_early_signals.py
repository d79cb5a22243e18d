"""A signal at any moment of a command, also while its imports run: one line, status 130, no traceback."""

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from helpers.machine import load_factor

import crankpress
from crankpress.acquire.capture import record
from crankpress.acquire.sim.testbed import SimTestBed
from crankpress.recording.reader import open_recording

#: The repository: a traceback through none of its files came before crankpress's first line ran.
REPO = Path(crankpress.__file__).resolve().parents[1]

#: 20 delays after the start, spread over the imports (numba, numpy: the first ~1 s) and the work.
DELAYS_S = np.round(np.linspace(0.05, 1.0, 20), 3)


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    d = tmp_path_factory.mktemp("early")
    record(SimTestBed(speed_rpm=1500, load_nm=8, cycles=30, seed=3), d / "r.mcap", progress=False)
    return d / "r.mcap"


def _before_crankpress(status: int, stderr: str, sig: signal.Signals) -> bool:
    """Whether the signal came while Python itself started (the interpreter, its site module and
    .pth files such as an editable install's finder, runpy finding the package: ~50 ms on an idle
    machine, more on a loaded one), before any line of crankpress could run: SIGTERM's default
    action (no output), or Python's KeyboardInterrupt traceback through no file of the repository."""
    if status == -sig and not stderr:
        return True
    files = re.findall(r'File "([^"]+)"', stderr)
    return ("KeyboardInterrupt" in stderr and bool(files)
            and not any(_ours(f) for f in files if not f.startswith("<")))


def _ours(file: str) -> bool:
    """A file of crankpress's source (the repository, not the environment installed inside it)."""
    path = Path(file).resolve()
    return path.is_relative_to(REPO) and not path.is_relative_to(Path(sys.prefix).resolve())


def _signalled(argv: list[str], sig: signal.Signals, delay_s: float) -> tuple[int, str]:
    proc = subprocess.Popen([sys.executable, "-m", "crankpress", *argv], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    time.sleep(delay_s)
    if proc.poll() is None:
        os.kill(proc.pid, sig)
    _, stderr = proc.communicate(timeout=120)
    return proc.returncode, stderr


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_signal_at_any_early_moment_ends_in_one_line(recording, tmp_path, sig):
    seen = set()
    for i, delay_s in enumerate(DELAYS_S):
        out = tmp_path / f"p{i}.mcap"
        status, stderr = _signalled(["process", str(recording), "-o", str(out), "-q"], sig, float(delay_s))
        if _before_crankpress(status, stderr, sig):
            # Python's start-up: 0.3 s with a core to spare, longer where other work holds the cores
            assert delay_s <= 0.3 * load_factor(), (delay_s, status, stderr)
            continue
        assert "Traceback" not in stderr and "Error" not in stderr, (delay_s, stderr)
        assert status in (130, 0), (delay_s, status, stderr)
        if status == 130:
            want = "interrupted" if sig == signal.SIGINT else "interrupted by SIGTERM"
            assert stderr.strip().splitlines()[-1] == want, (delay_s, stderr)
            assert not [p for p in tmp_path.glob(f"p{i}.mcap*") if p != out], (delay_s, stderr)  # nothing unfinished
            if out.exists():  # the signal came after the output was put in place whole
                assert f"note: {out} was written whole before the signal; kept" in stderr, (delay_s, stderr)
                open_recording(out)  # a whole recording: an unfinished one raises IncompleteRecordingError
        seen.add(status)
    assert 130 in seen  # the delays reach into the command, not only after it


def test_interrupted_from_python_restores_the_handlers(tmp_path):
    """``main([...])`` from Python (a test, a notebook) leaves the caller's handlers as they were."""
    from crankpress.cli import main

    before = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    assert main(["sim-config", "-o", str(tmp_path / "s.toml")]) == 0
    assert {s: signal.getsignal(s) for s in before} == before


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_turned_into_another_exception_still_ends_as_interrupted(recording, tmp_path, monkeypatch, capsys,
                                                                         sig):
    """A signal during an import of the command (numpy's C extensions turn the KeyboardInterrupt
    into ``ImportError: initialization failed``) ends the command as interrupted, status 130,
    not as an internal error."""
    import crankpress.cli.process as command
    from crankpress.cli import main

    def interrupted_import(args):
        try:
            signal.raise_signal(sig)
        except KeyboardInterrupt as exc:
            raise ImportError("initialization failed") from exc

    monkeypatch.setattr(command, "run_process", interrupted_import)
    assert main(["process", str(recording), "-o", str(tmp_path / "p.mcap")]) == 130
    want = "interrupted" if sig == signal.SIGINT else "interrupted by SIGTERM"
    assert capsys.readouterr().err.strip().splitlines()[-1] == want


@pytest.mark.slow
def test_first_sigterm_ends_the_simulators_pre_roll(tmp_path):
    """The simulator's pre-roll yields nothing until the trigger (60 s of simulated warm-up here,
    tens of seconds of work); the first SIGTERM ends it within a second or two."""
    bed = tmp_path / "bed.toml"
    bed.write_text("[dyno]\npreroll_s = 60.0\n")
    proc = subprocess.Popen([sys.executable, "-m", "crankpress", "record", "--config", str(bed), "--cycles", "50",
                             "-o", str(tmp_path / "x.mcap"), "-q"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    deadline = time.monotonic() + 60
    while not list(tmp_path.glob("x.mcap.*.partial")) and time.monotonic() < deadline:
        time.sleep(0.05)  # the recorder's file is open: the source's pre-roll is running
    time.sleep(0.5)
    assert proc.poll() is None
    t0 = time.monotonic()
    os.kill(proc.pid, signal.SIGTERM)
    _, stderr = proc.communicate(timeout=120)
    assert time.monotonic() - t0 < 5.0, stderr
    assert proc.returncode == 130 and "Traceback" not in stderr, stderr
    assert stderr.strip().splitlines()[-1].startswith("interrupted by SIGTERM"), stderr


def test_an_interrupt_python_swallows_is_raised_again():
    """A signal handled inside a ``__del__`` (or a weakref callback of an import, a ctypes callback):
    Python prints its KeyboardInterrupt as "Exception ignored" and goes on; the command must still
    end as interrupted, so it is raised again right after."""
    from crankpress.cli.signals import command_signals

    class Finalised:
        def __del__(self):
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.05)  # the handler runs here, inside __del__

    hook = sys.unraisablehook
    previous = command_signals("work")
    try:
        with pytest.raises(KeyboardInterrupt) as caught:
            Finalised()
            for _ in range(100):  # 1 s: the interrupt must come back within it
                time.sleep(0.01)
        assert caught.value.args == ("SIGINT",)
    finally:
        command_signals("restore", previous)
    assert sys.unraisablehook is hook  # the hook before the command's work is back


def test_after_a_signal_the_half_made_objects_it_leaves_are_not_printed(capsys):
    """An exception Python cannot pass on (a ``__del__`` of an object whose constructor the
    interrupt cut) is not printed once a stop signal came, and is printed before one."""
    from crankpress.cli import signals

    class HalfMade:
        def __del__(self):
            raise AttributeError("'PipelineTuningOptions' object has no attribute '_as_parameter_'")

    hook = sys.unraisablehook
    previous = signals.command_signals("work")
    try:
        sys.unraisablehook = signals._swallowed  # pytest's own hook would record it instead of printing
        signals._hook_before[:] = [sys.__unraisablehook__]
        HalfMade()
        before = capsys.readouterr().err
        signals._raised.append("SIGTERM")
        HalfMade()
        after = capsys.readouterr().err
    finally:
        signals._raised.clear()
        signals.command_signals("restore", previous)
        sys.unraisablehook = hook
    assert "_as_parameter_" in before
    assert after == ""


def test_a_signal_after_the_output_is_written_keeps_it_and_says_so(recording, tmp_path, monkeypatch, capsys):
    """Ctrl-C while ``process`` prints its summary, its output already in place: status 130, the
    output kept whole (the same bytes as an uninterrupted run) and named above the line."""
    from crankpress.cli import main
    from crankpress.process import offline

    assert main(["process", str(recording), "-o", str(tmp_path / "whole.mcap"), "-q"]) == 0

    def interrupted(summary):
        raise KeyboardInterrupt

    monkeypatch.setattr(offline, "format_summary", interrupted)
    capsys.readouterr()
    out = tmp_path / "p.mcap"
    assert main(["process", str(recording), "-o", str(out), "-q"]) == 130
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"note: {out} was written whole before the signal; kept", "interrupted"]
    assert out.read_bytes() == (tmp_path / "whole.mcap").read_bytes()
    monkeypatch.setattr(offline, "plan_processing", lambda *a, **k: (_ for _ in ()).throw(KeyboardInterrupt()))
    assert main(["process", str(recording), "-o", str(tmp_path / "q.mcap"), "-q"]) == 130
    assert capsys.readouterr().err.strip().splitlines() == ["interrupted"]  # nothing written, nothing named
