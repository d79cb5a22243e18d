"""Every command writes its output one way (crankpress.recording.output): never over an
input, never shared by two writers, never left looking complete after a failure."""

import errno
import io
import os
import shutil
import signal
import subprocess
import sys
import time

import can
import pytest
from helpers.can_logs import ecu
from helpers.cli import processed_run

from crankpress.cli import main
from crankpress.process.offline import process_recording
from crankpress.recording import recorder as recorder_module
from crankpress.recording.output import AtomicOutput, OutputExistsError, OutputIsInputError, atomic_output
from crankpress.recording.reader import open_recording

RERUN = os.path.join(os.path.dirname(sys.executable), "rerun")


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """coast.mcap, run.mcap, enc.json, p.mcap (processed), m.json (a model), bed.toml, log.blf."""
    d = processed_run(tmp_path_factory.mktemp("outputs"), cycles=30, seed=4, output="p.mcap")
    assert main(["train", str(d / "p.mcap"), "-o", str(d / "m"), "--epochs", "2", "--train-cycles", "10",
                 "--schedule", "repeat", "--val-cycles", "10", "--gap", "0", "--no-baselines",
                 "--inputs", "alpha_synth", "-q"]) == 0
    assert main(["sim-config", "-o", str(d / "bed.toml")]) == 0
    w = can.BLFWriter(str(d / "log.blf"))
    for m in ecu(False).frames():
        w.on_message_received(m)
    w.stop()
    shutil.copy(d / "p.mcap", d / "pj.json")  # a processed recording under a name train -o can reach
    return d


def _leftovers(d):
    return sorted(p.name for p in d.iterdir() if p.name.endswith(".partial") or ".incomplete" in p.name)


# (command line with {d} for the folder, the input it names as output, takes --overwrite)
SAME_FILE = {
    "process": (["process", "{d}/run.mcap", "-o", "{d}/run.mcap", "-q"], "run.mcap", True),
    "process onto its --encoder": (["process", "{d}/run.mcap", "--encoder", "{d}/enc.json", "-o", "{d}/enc.json",
                                    "-q"], "enc.json", True),
    "predict": (["predict", "--model", "{d}/m.json", "{d}/p.mcap", "-o", "{d}/p.mcap"], "p.mcap", True),
    "predict onto the model": (["predict", "--model", "{d}/m.json", "{d}/p.mcap", "-o", "{d}/m.json"], "m.json", True),
    "import": (["import", "{d}/log.blf", "-o", "{d}/log.blf", "-q"], "log.blf", True),
    "recover": (["recover", "{d}/run.mcap", "-o", "{d}/run.mcap"], "run.mcap", True),
    "calibrate": (["calibrate", "{d}/coast.mcap", "-o", "{d}/coast.mcap"], "coast.mcap", False),
    "train": (["train", "{d}/pj.json", "-o", "{d}/pj", "--epochs", "1", "--train-cycles", "10", "--val-cycles",
               "10", "--gap", "0", "--no-baselines", "--inputs", "alpha_synth", "-q"], "pj.json", False),
    "record onto its --config": (["record", "--config", "{d}/bed.toml", "--cycles", "2", "-o", "{d}/bed.toml",
                                  "-q"], "bed.toml", True),
}
CASES = [(name, ow) for name, (_, _, takes) in SAME_FILE.items() for ow in ((False, True) if takes else (False,))]


@pytest.mark.parametrize(("name", "overwrite"), CASES, ids=[f"{n}{' --overwrite' * o}" for n, o in CASES])
def test_output_that_is_an_input_is_refused(files, capsys, name, overwrite):
    argv, victim, _ = SAME_FILE[name]
    argv = [a.format(d=files) for a in argv] + (["--overwrite"] if overwrite else [])
    before = (files / victim).read_bytes()
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "is the input" in err and victim in err, err
    assert (files / victim).read_bytes() == before
    assert _leftovers(files) == []


def test_view_refuses_to_save_over_its_input(files, capsys):
    rrd = files / "view.rrd"
    rrd.write_bytes(b"not a real rrd")
    assert main(["view", str(files / "run.mcap"), "--model", str(rrd), "-o", str(rrd)]) == 2
    assert "is the input" in capsys.readouterr().err
    assert rrd.read_bytes() == b"not a real rrd"
    rrd.unlink()


def test_same_file_through_another_name_is_refused(tmp_path):
    src = tmp_path / "a.bin"
    src.write_bytes(b"data")
    os.link(src, tmp_path / "b.bin")  # a hard link: another name, the same file
    for out in (tmp_path / "b.bin", tmp_path / "sub" / ".." / "a.bin"):
        with pytest.raises(OutputIsInputError, match="is the input"):
            with atomic_output(out, inputs=[src], overwrite=True):
                pass
    assert src.read_bytes() == b"data" and not (tmp_path / "sub").exists()


def test_two_writers_exactly_one_wins(tmp_path):
    out = tmp_path / "x.json"
    a, b = AtomicOutput(out), AtomicOutput(out)
    ta, tb = a.begin(), b.begin()
    assert ta != tb  # never a shared temporary file
    ta.write_text("a")
    tb.write_text("b")
    a.commit()
    with pytest.raises(OutputExistsError, match="another process"):
        b.commit()
    assert out.read_text() == "a"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x.json"]


def test_overwrite_replaces_only_after_success(tmp_path):
    out = tmp_path / "x.json"
    out.write_text("old")
    with pytest.raises(RuntimeError):
        with atomic_output(out, overwrite=True) as tmp:
            tmp.write_text("half")
            assert out.read_text() == "old"
            raise RuntimeError("failed midway")
    assert out.read_text() == "old"
    with atomic_output(out, overwrite=True) as tmp:
        tmp.write_text("new")
    assert out.read_text() == "new" and sorted(p.name for p in tmp_path.iterdir()) == ["x.json"]


@pytest.mark.slow
def test_two_concurrent_process_runs(files, tmp_path):
    out = tmp_path / "pp.mcap"
    cmd = [sys.executable, "-m", "crankpress", "process", str(files / "run.mcap"), "--encoder",
           str(files / "enc.json"), "-o", str(out), "-q"]
    procs = [subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for _ in range(2)]
    results = [(p.wait(timeout=300), p.stderr.read()) for p in procs]
    codes = sorted(rc for rc, _ in results)
    assert codes == [0, 2], results
    loser = next(err for rc, err in results if rc == 2)
    assert str(out) in loser and ("another process" in loser or "exists" in loser), loser
    check = subprocess.run([RERUN, "mcap", "check", str(out)], capture_output=True, text=True)
    assert check.returncode == 0, check.stdout + check.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["pp.mcap"]


class _FullDisk(io.FileIO):
    """A file on a disk that fills up after ``limit`` bytes (ENOSPC, as the OS reports it)."""

    limit = 0

    def write(self, b):
        if self.tell() + len(b) > self.limit:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return super().write(b)


def _disk_full_after(monkeypatch, limit):
    _FullDisk.limit = limit
    monkeypatch.setattr(recorder_module, "open", lambda path, mode: _FullDisk(path, mode), raising=False)


def test_disk_full_while_processing_leaves_nothing(files, tmp_path, monkeypatch):
    _disk_full_after(monkeypatch, 200_000)
    with pytest.raises(OSError, match="No space left"):
        process_recording(files / "run.mcap", tmp_path / "pp.mcap", progress=False)
    assert list(tmp_path.iterdir()) == []


def test_disk_full_while_importing_leaves_nothing(files, tmp_path, monkeypatch, capsys):
    _disk_full_after(monkeypatch, 5_000)
    assert main(["import", str(files / "log.blf"), "-o", str(tmp_path / "log.mcap"), "-q"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("error:") and "No space left" in err[-1]
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("what", ["calibrate", "train", "recover"])
def test_failed_fsync_leaves_no_output(files, tmp_path, monkeypatch, capsys, what):
    def full(fd):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    argv = {"calibrate": ["calibrate", str(files / "coast.mcap"), "-o", str(tmp_path / "enc.json")],
            "train": ["train", str(files / "p.mcap"), "-o", str(tmp_path / "m"), "--epochs", "1", "--train-cycles",
                      "10", "--val-cycles", "10", "--gap", "0", "--inputs", "alpha_synth", "-q"],
            "recover": ["recover", str(files / "run.mcap"), "-o", str(tmp_path / "fixed.mcap")]}[what]
    monkeypatch.setattr(os, "fsync", full)
    assert main(argv) == 2  # one line on stderr, no traceback (the CLI's error handling)
    assert "No space left" in capsys.readouterr().err.strip().splitlines()[-1]
    assert list(tmp_path.iterdir()) == []


@pytest.mark.slow
def test_ctrl_c_during_record_keeps_an_incomplete_file(tmp_path):
    out = tmp_path / "run.mcap"
    proc = subprocess.Popen([sys.executable, "-m", "crankpress", "record", "--cycles", "400", "-q", "-o", str(out)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while proc.poll() is None and time.monotonic() < deadline:
        part = next(iter(tmp_path.glob("run.mcap.*.partial")), None)
        if part is not None and part.stat().st_size > 2_000_000:
            proc.send_signal(signal.SIGINT)
            break
        time.sleep(0.01)
    rc = proc.wait(timeout=60)
    err = proc.stderr.read()
    assert rc == 130, err
    kept = tmp_path / "run.incomplete.mcap"
    assert str(kept) in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.incomplete.mcap"]  # nothing under run.mcap
    rec = open_recording(kept, allow_incomplete=True)
    assert sum(t.count for t in rec.topics() if t.topic == "/raw/adc") > 0
    first = next(rec.iter_messages(["/raw/adc"]))
    assert first[1] >= 0


def test_keyboard_interrupt_in_a_recorder(tmp_path):
    from crankpress.acquire.capture import record
    from crankpress.acquire.sim.testbed import SimTestBed

    out = tmp_path / "run.mcap"
    n = 0

    def interrupt(block):
        nonlocal n
        n += 1
        if n == 40:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        record(SimTestBed(cycles=20), out, listeners=[interrupt], progress=False,
               keep_partial_as=tmp_path / "run.incomplete.mcap")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.incomplete.mcap"]
    got = list(open_recording(tmp_path / "run.incomplete.mcap", allow_incomplete=True).iter_messages())
    assert len(got) >= 39  # every block written before the interrupt
    with pytest.raises(KeyboardInterrupt):  # an import (no keep_partial_as) leaves nothing at all
        n = 0
        record(SimTestBed(cycles=20), tmp_path / "imp.mcap", listeners=[interrupt], progress=False)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.incomplete.mcap"]


@pytest.mark.slow
def test_two_concurrent_record_overwrite_runs(tmp_path):
    """Two `record --overwrite` runs to one file: each writes its own temporary file, so the
    output is exactly one run's recording (its metadata with its own data), never a mix."""
    out = tmp_path / "r.mcap"
    refs = {}
    for seed in (1, 2):
        refs[seed] = tmp_path / f"ref{seed}.mcap"
        assert main(["record", "--cycles", "12", "--seed", str(seed), "-q", "-o", str(refs[seed])]) == 0
    out.write_bytes(b"an older file")
    procs = [subprocess.Popen([sys.executable, "-m", "crankpress", "record", "--cycles", "12", "--seed", str(seed),
                               "--overwrite", "-q", "-o", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True) for seed in (1, 2)]
    results = [(p.wait(timeout=300), p.stderr.read()) for p in procs]
    assert all(rc == 0 for rc, _ in results) or sorted(rc for rc, _ in results) == [0, 2], results
    check = subprocess.run([RERUN, "mcap", "check", str(out)], capture_output=True, text=True)
    assert check.returncode == 0, check.stdout + check.stderr
    seed = open_recording(out).metadata["seed"]
    assert out.read_bytes() == refs[seed].read_bytes()  # one whole run, byte for byte
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.mcap", "ref1.mcap", "ref2.mcap"]
