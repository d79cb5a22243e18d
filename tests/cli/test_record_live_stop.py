"""``record --process --results-can`` ended by a stop signal mid-run (in-process): the kept derived
file holds what ``crankpress process`` of the kept raw file gives, message for message, marked
interrupted, and the results on CAN are those of its every cycle (a four-cylinder engine, not the
simulator's default three)."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import can
import cantools
import numpy as np
import pytest
from helpers.cli import four_cylinder_bed
from helpers.mcap_files import messages_by_topic

from crankpress.acquire.capture import request_stop
from crankpress.cli import main
from crankpress.process.can_results import DEFAULT_BASE_ID, can_figures, shipped_dbc_path
from crankpress.recording.blocks import CycleMetrics
from crankpress.recording.info import read_info
from crankpress.recording.reader import open_recording

pytestmark = pytest.mark.slow

def _kinematics(path: Path) -> dict[str, bytes]:
    """The kinematics of a derived file, concatenated (the live file's blocks are cut otherwise)."""
    blocks = list(open_recording(path).blocks("/derived/kinematics"))
    return {f: np.concatenate([getattr(b, f) for b in blocks]).tobytes() for f in ("t_s", "omega_rad_s",
                                                                                  "alpha_rad_s2")}


def _stop_when_writing(tmp: Path, name: str, size_bytes: int) -> threading.Thread:
    """Ask the running recording to stop, as a SIGINT does, once its partial file holds ``size_bytes``."""
    def watch() -> None:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            if any(p.stat().st_size > size_bytes for p in tmp.glob(f"{name}.*.partial")):
                request_stop("SIGINT")  # what the SIGINT handler of `record` calls
                return
            time.sleep(0.05)

    t = threading.Thread(target=watch, daemon=True)
    t.start()
    return t


def test_stopped_live_processing_equals_processing_the_kept_file(tmp_path):
    four_cylinder_bed(tmp_path)
    out = tmp_path / "run.mcap"
    with can.Bus(interface="virtual", channel="live-stop") as rx:
        watcher = _stop_when_writing(tmp_path, out.name, 2_000_000)
        rc = main(["record", "--config", str(tmp_path / "bed.toml"), "--rpm", "1700", "--load", "25",
                   "--cycles", "2000", "--seed", "4", "--process", "--results-can", "virtual:live-stop",
                   "-o", str(out), "-q"])
        watcher.join()
        frames = []
        while (msg := rx.recv(timeout=0.2)) is not None:
            frames.append(msg)
    assert rc == 130
    raw, live = tmp_path / "run.incomplete.mcap", tmp_path / "run_processed.incomplete.mcap"
    assert not out.exists() and raw.exists() and live.exists()
    stop = open_recording(raw).metadata["interrupted"]
    assert stop["signal"] == "SIGINT" and 10 < stop["cycles"] < 2000  # stopped mid-run
    assert main(["process", str(raw), "-o", str(tmp_path / "offline.mcap"), "-q"]) == 0

    got, want = messages_by_topic(live), messages_by_topic(tmp_path / "offline.mcap")
    for topic in ("/derived/cycles", "/derived/misfire", "/derived/merged", "/derived/pressure"):
        assert len(got[topic]) == len(want[topic]) > 0 and got[topic] == want[topic], topic
    assert _kinematics(live) == _kinematics(tmp_path / "offline.mcap")
    kinds = [m.kind for m in open_recording(live).blocks("/events")]
    assert kinds == [m.kind for m in open_recording(tmp_path / "offline.mcap").blocks("/events")] + ["interrupted"]
    metrics = [b for b in open_recording(live).blocks("/derived/cycles") if isinstance(b, CycleMetrics)]
    assert {b.cylinder for b in metrics} == {1, 2, 3, 4}
    # the kept derived file says the duration of the kept raw one
    assert read_info(live).duration_s == read_info(raw).duration_s is not None

    # every cycle of the file went out on CAN, the last ones (still held by the stages at the stop) too
    db = cantools.database.load_file(shipped_dbc_path())
    per_cylinder = -(-len(can_figures()) // 3)
    figure_frames = [f for f in frames if f.arbitration_id != DEFAULT_BASE_ID]
    assert len(figure_frames) == per_cylinder * len(metrics)
    status = [db.decode_message(f.arbitration_id, f.data) for f in frames if f.arbitration_id == DEFAULT_BASE_ID]
    assert status[-1]["status_state"] == "finished"
    assert status[-1]["status_last_cycle"] == max(b.cycle for b in metrics)


# ---- a record refused or ended with nothing: no file left, a --viewer save's partial .rrd neither ----
def test_a_results_bus_that_fails_leaves_no_partial_rrd(tmp_path, capsys):
    out = tmp_path / "run.mcap"
    assert main(["record", "--cycles", "3", "--process", "--results-can", "nosuch_interface:0",
                 "--viewer", "save", str(tmp_path / "view.rrd"), "-o", str(out), "-q"]) == 2
    assert "--results-can nosuch_interface:0: cannot open the bus" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == []  # hidden .view.rrd.*.partial files included


def test_a_live_can_recording_that_received_nothing_leaves_no_partial_rrd(tmp_path, capsys):
    """A silent bus, the recording stopped as by SIGINT: NothingReceived, and neither a recording nor the
    viewer's file is left."""
    engine = tmp_path / "bed" / "engine.toml"
    engine.parent.mkdir()
    assert main(["engine-config", "-o", str(engine)]) == 0
    t = _stop_when_writing(tmp_path, "run.mcap", -1)  # the recorder's file is open: the source listens
    rc = main(["record", "--source", "can", "--interface", "virtual", "--channel", "live-stop-silent",
               "--engine", str(engine), "--process", "--viewer", "save", str(tmp_path / "view.rrd"),
               "-o", str(tmp_path / "run.mcap"), "-q"])
    t.join()
    err = capsys.readouterr().err.strip().splitlines()[-1]
    # the error names the source, not the engine file the command read
    assert rc == 2 and err.startswith("error: --source can: received nothing in "), err
    assert "from can virtual:live-stop-silent: no file kept" in err and str(engine) not in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bed"]
