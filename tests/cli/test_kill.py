"""Commands killed with SIGKILL at random points leave nothing that looks complete.

Each command runs as a real process (``python -m crankpress ...``) and is killed after a
random delay drawn over its measured run time (imports included, so some kills land in
start-up and some after the end). Then: either it had finished (the output is whole: it
opens as what it claims to be; a kill can land after the final rename) or the final output name does not exist
- only names that say they are unfinished (``*.partial``, ``*.incomplete.mcap``) may be
left. A killed ``record`` loses at most its last chunk: ``recover`` gives back every
message of the chunks the killed file holds whole, and they equal the reference run's.

``CRANKPRESS_KILL_N`` kill points per command (default 2 in ``make test``; ``make fuzz``
runs 20).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from helpers.cli import processed_run
from mcap.reader import make_reader

from crankpress.recording.reader import open_recording
from crankpress.recording.recover import recover

N_KILLS = int(os.environ.get("CRANKPRESS_KILL_N", "2"))
UNFINISHED = (".partial", ".incomplete.mcap")


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """coast.mcap, run.mcap, enc.json, p.mcap (processed) and a small model m.json."""
    d = processed_run(tmp_path_factory.mktemp("kill"), cycles=40, seed=8, output="p.mcap")
    _cp(["train", str(d / "p.mcap"), "-o", str(d / "m"), *TRAIN])
    return d


TRAIN = ["--epochs", "20", "--hidden", "6", "--train-cycles", "10", "--val-cycles", "5", "--gap", "0", "-q"]

# name -> (arguments with {d} = inputs folder and {o} = output stem, output files, final output to check)
COMMANDS = {
    "record": (["record", "--rpm", "1200", "--load", "12", "--cycles", "30", "--seed", "3", "-q", "-o", "{o}.mcap"],
               ("{o}.mcap",)),
    "import": (["import", "{d}/log.blf", "-q", "-o", "{o}.mcap"], ("{o}.mcap",)),
    "process": (["process", "{d}/run.mcap", "--encoder", "{d}/enc.json", "-q", "-o", "{o}.mcap"], ("{o}.mcap",)),
    "predict": (["predict", "--model", "{d}/m.json", "{d}/p.mcap", "-o", "{o}.mcap"], ("{o}.mcap",)),
    "train": (["train", "{d}/p.mcap", "-o", "{o}", *TRAIN], ("{o}.json",)),
    "calibrate": (["calibrate", "{d}/coast.mcap", "-o", "{o}.json"], ("{o}.json",)),
}


def _cp(args, **kw):
    return subprocess.run([sys.executable, "-m", "crankpress", *args], check=True, capture_output=True, **kw)


def _argv(name, d, o):
    args, outs = COMMANDS[name]
    return ([a.format(d=d, o=o) for a in args], [o_.format(o=o) for o_ in outs])


def _whole(name: str, path: str) -> None:
    """The finished output of command ``name`` opens as what it claims to be."""
    if path.endswith(".mcap"):
        assert open_recording(path).complete
    elif name == "train":
        from crankpress.model.workflow import load_bundle

        load_bundle(path)
    else:
        from crankpress.process.calibration import EncoderCalibration

        EncoderCalibration.load(path)


@pytest.fixture(scope="module")
def blf(files):
    import can
    from helpers.can_logs import ecu

    w = can.BLFWriter(str(files / "log.blf"))
    for m in ecu(False).frames():
        w.on_message_received(m)
    w.stop()
    return files / "log.blf"


@pytest.mark.parametrize("name", list(COMMANDS))
@pytest.mark.slow
def test_killed_command_leaves_nothing_that_looks_complete(files, blf, tmp_path, name):
    ref_dir = tmp_path / "ref"
    ref_dir.mkdir()
    argv, outs = _argv(name, files, ref_dir / "out")
    t0 = time.monotonic()
    _cp(argv)
    run_s = time.monotonic() - t0
    for out in outs:
        _whole(name, out)
    rng = np.random.default_rng(abs(hash(name)) % 2**32)
    outcomes = {"killed": 0, "finished": 0}
    need = min(N_KILLS, 2) * 0.5
    i = -1
    # N_KILLS kill points; more (up to 3 N_KILLS) while too few landed before the end, as
    # happens when the reference run was slowed by the machine and every kill comes late
    while (i := i + 1) < N_KILLS or (outcomes["killed"] < need and i < 3 * N_KILLS):
        work = tmp_path / f"k{i}"
        work.mkdir()
        argv, outs = _argv(name, files, work / "out")
        t_start = time.monotonic()
        proc = subprocess.Popen([sys.executable, "-m", "crankpress", *argv], stdout=subprocess.DEVNULL,
                                stderr=subprocess.PIPE)
        delay = float(rng.uniform(0.3, 1.05)) * run_s
        try:
            proc.wait(timeout=delay)
        except subprocess.TimeoutExpired:
            os.kill(proc.pid, signal.SIGKILL)
        rc = proc.wait(timeout=60)
        if rc == 0:  # a run that beat its kill: the next kill points are drawn over its run time
            run_s = min(run_s, time.monotonic() - t_start)
        left = sorted(p.name for p in work.iterdir())
        if rc == 0:
            outcomes["finished"] += 1
            for out in outs:
                _whole(name, out)
            assert not [n for n in left if n.endswith(UNFINISHED)], left
            continue
        assert rc == -signal.SIGKILL, (rc, proc.stderr.read().decode())
        outcomes["killed"] += 1
        looks_done = [n for n in left if not n.endswith(UNFINISHED)]
        if name == "train" and looks_done and not Path(outs[0]).exists():
            # killed between the renames of the bundle's files: the main JSON, moved last, is
            # absent, so the set does not load and does not look complete
            from crankpress.model.io import ModelFileError
            from crankpress.model.workflow import load_bundle

            with pytest.raises(ModelFileError):
                load_bundle(outs[0])
            continue
        if looks_done:  # killed after its output was moved into place: it must be whole
            outcomes["finished"] += 1
            for out in outs:
                _whole(name, out)
            continue
        if name == "record":
            _check_killed_recording(work, ref_dir / "out.mcap")
    assert outcomes["killed"] >= need, outcomes


def _check_killed_recording(work, ref):
    """recover keeps every chunk the killed file holds whole, equal to the reference run's."""
    partial = next(iter(work.glob("*.partial")), None)
    if partial is None or partial.stat().st_size < 64:  # killed before the recording began
        return
    data = partial.read_bytes()
    ref_bytes = ref.read_bytes()
    assert data == ref_bytes[: len(data)]  # deterministic run: the killed file is a prefix
    with open(ref, "rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    whole = [c for c in chunks if c.chunk_start_offset + c.chunk_length <= len(data)]
    fixed = work / "fixed.mcap"
    try:
        recover(partial, fixed)
    except Exception:
        assert not whole, "recover failed on a killed recording that holds whole chunks"
        return
    got = [(t, m) for t, m, _ in open_recording(fixed).iter_messages()]
    want = [(t, m) for t, m, _ in open_recording(ref).iter_messages()
            if any(c.message_start_time <= m <= c.message_end_time for c in whole)]
    assert len(got) >= len(want)
    ref_msgs = [(t, m) for t, m, _ in open_recording(ref).iter_messages()]
    assert got == ref_msgs[: len(got)]
