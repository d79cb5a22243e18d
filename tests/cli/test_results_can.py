"""``record --process --results-can`` over python-can's virtual bus: every cycle and cylinder of the
processed file arrives, in cycle order, with no frame lost, and decodes with the shipped DBC to
the same figures within its resolution (a three- and a four-cylinder engine); a bus that cannot
be opened is refused before anything is recorded; ``results-dbc`` and ``results-log``."""

from __future__ import annotations

import math
from pathlib import Path

import can
import cantools
import pytest
from helpers.cli import four_cylinder_bed

from crankpress.cli import main
from crankpress.process.can_results import (
    DEFAULT_BASE_ID,
    ID_STRIDE,
    can_figures,
    figure_encoding,
    results_dbc,
    shipped_dbc_path,
)
from crankpress.recording.blocks import CycleMetrics
from crankpress.recording.reader import open_recording

pytestmark = pytest.mark.slow

def _record_live(tmp: Path, cylinders: int, channel: str) -> tuple[list, list]:
    """Record 10 cycles with --process --results-can virtual:CHANNEL; (frames received, metrics of the file)."""
    args = ["record", "--cycles", "10", "--rpm", "1500", "--load", "15", "--process",
            "--results-can", f"virtual:{channel}", "-o", str(tmp / "run.mcap"), "-q"]
    if cylinders == 4:
        args += ["--config", str(four_cylinder_bed(tmp))]
    with can.Bus(interface="virtual", channel=channel) as rx:
        assert main(args) == 0
        frames = []
        while (msg := rx.recv(timeout=0.2)) is not None:
            frames.append(msg)
    metrics = [b for _, _, b in open_recording(tmp / "run_processed.mcap").iter_messages(["/derived/cycles"])
               if isinstance(b, CycleMetrics)]
    return frames, metrics


@pytest.fixture(scope="module", params=[3, 4])
def live(request, tmp_path_factory):
    tmp = tmp_path_factory.mktemp(f"results_can_{request.param}")
    frames, metrics = _record_live(tmp, request.param, f"results{request.param}")
    return request.param, frames, metrics, tmp


@pytest.fixture(scope="module")
def shipped():
    return cantools.database.load_file(shipped_dbc_path())


def test_every_cycle_and_cylinder_decodes_to_its_figures(live, shipped):
    cylinders, frames, metrics, _ = live
    per_cylinder = -(-len(can_figures()) // 3)
    figure_frames = [f for f in frames if f.arbitration_id != DEFAULT_BASE_ID]
    assert {b.cylinder for b in metrics} == set(range(1, cylinders + 1))
    assert len({b.cycle for b in metrics}) >= 7
    assert len(figure_frames) == per_cylinder * len(metrics)  # none lost, none extra
    in_cycle_order = sorted(metrics, key=lambda b: (b.cycle, b.cylinder))  # the chain hands them on as they end
    for k, b in enumerate(in_cycle_order):
        mine = figure_frames[k * per_cylinder:(k + 1) * per_cylinder]
        assert [f.arbitration_id for f in mine] == [DEFAULT_BASE_ID + ID_STRIDE * b.cylinder + g
                                                    for g in range(per_cylinder)]
        got = {}
        for f in mine:
            got.update({n.split("_", 1)[1]: v for n, v in shipped.decode_message(f.arbitration_id, f.data).items()})
        assert got["cycle_counter"] == b.cycle % 256 and got["flags"] == b.flags
        for name in can_figures():
            value = getattr(b, name)
            if math.isnan(value):
                assert got[name] == "invalid", (b.cycle, b.cylinder, name)
            else:
                assert got[name] == pytest.approx(value, abs=figure_encoding(name).scale_per_bit / 2 + 1e-9), \
                    (b.cycle, b.cylinder, name)


def test_status_frames_count_every_cycle(live, shipped):
    cylinders, frames, metrics, _ = live
    status = [shipped.decode_message(f.arbitration_id, f.data) for f in frames if f.arbitration_id == DEFAULT_BASE_ID]
    cycles = sorted({b.cycle for b in metrics})
    assert [s["status_counter"] for s in status] == list(range(len(status)))  # no status frame lost
    assert status[0]["status_state"] == "started" and status[0]["status_last_cycle"] == "none"
    assert [s["status_last_cycle"] for s in status[1:-1]] == cycles  # one after each cycle
    assert status[-1]["status_state"] == "finished" and status[-1]["status_last_cycle"] == cycles[-1]
    assert {s["status_cylinders"] for s in status} == {cylinders}
    assert {s["status_figures"] for s in status} == {len(can_figures())}


def test_results_log_of_the_processed_file_matches_the_bus(live, shipped):
    """``results-log`` writes the same frames (payloads) that were sent live."""
    _, frames, _, tmp = live
    out = tmp / "results.blf"
    if not out.exists():
        assert main(["results-log", str(tmp / "run_processed.mcap"), "-o", str(out)]) == 0
    logged = list(can.LogReader(str(out)))
    assert [(m.arbitration_id, bytes(m.data)) for m in logged] == [(f.arbitration_id, bytes(f.data)) for f in frames]


@pytest.mark.parametrize("bus, says", [
    ("socketcan:nosuch_can9", "--results-can socketcan:nosuch_can9: cannot open the bus"),
    ("nosuch_interface:0", "--results-can nosuch_interface:0: cannot open the bus"),
])
def test_a_bus_that_fails_is_refused_before_recording(tmp_path, capsys, bus, says):
    out = tmp_path / "run.mcap"
    assert main(["record", "--cycles", "3", "--process", "--results-can", bus, "-o", str(out), "-q"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"error: {says}"), err
    assert "Traceback" not in err[0]
    assert not out.exists() and not list(tmp_path.iterdir())


@pytest.mark.parametrize("argv, says", [
    (["--results-can", "virtual:x"], "--results-can virtual:x: the results come from the live processing; add "
                                     "--process"),
    (["--process", "--results-bitrate", "500000"], "--results-bitrate: sets the results bus; add --results-can"),
    (["--process", "--results-can", "virtual:x", "--results-base-id", "0x700"], "--results-base-id 0x700:"),
])
def test_results_options_refused(tmp_path, capsys, argv, says):
    assert main(["record", "--cycles", "3", *argv, "-o", str(tmp_path / "run.mcap"), "-q"]) == 2
    assert says in capsys.readouterr().err
    assert not list(tmp_path.iterdir())


def test_results_of_a_recording_without_pressure_are_refused(tmp_path, capsys):
    """A CAN tooth stream has no pressure, so no per-cycle figures: `record --source can --process
    --results-can` and `process --results-can` of such a file are refused before anything is written,
    not run to send the status frames alone."""
    with can.Bus(interface="virtual", channel="no-pressure") as rx:
        assert main(["record", "--source", "can", "--interface", "virtual", "--channel", "no-pressure-teeth",
                     "--process", "--results-can", "virtual:no-pressure", "-o", str(tmp_path / "live.mcap"),
                     "-q"]) == 2
        assert ("--results-can virtual:no-pressure: --source can holds no cylinder pressure, so the processing "
                "derives no per-cycle figures to send") in capsys.readouterr().err
        assert not list(tmp_path.iterdir())
        raw = tmp_path / "teeth.mcap"
        assert main(["record", "--source", "sim-teeth", "--can", "--config", str(four_cylinder_bed(tmp_path)),
                     "--crank-wheel", "36-2-1", "--cycles", "6", "-o", str(raw), "-q"]) == 0
        capsys.readouterr()
        assert main(["process", str(raw), "--results-can", "virtual:no-pressure", "-o",
                     str(tmp_path / "p.mcap"), "-q"]) == 2
        assert f"--results-can virtual:no-pressure: {raw} holds no cylinder pressure" in capsys.readouterr().err
        assert not (tmp_path / "p.mcap").exists() and rx.recv(timeout=0.2) is None  # not a frame sent


def test_a_bus_without_a_channel_is_refused_by_the_parser(tmp_path, capsys):
    with pytest.raises(SystemExit):
        main(["record", "--process", "--results-can", "can0", "-o", str(tmp_path / "run.mcap")])
    assert "'can0': must be INTERFACE:CHANNEL" in capsys.readouterr().err


def test_results_dbc_writes_the_shipped_dbc_and_others(tmp_path):
    assert main(["results-dbc", "-o", str(tmp_path / "a.dbc")]) == 0
    assert (tmp_path / "a.dbc").read_text() == shipped_dbc_path().read_text()
    assert main(["results-dbc", "--results-fd", "--results-base-id", "0x600", "-o", str(tmp_path / "fd.dbc")]) == 0
    db = cantools.database.load_file(tmp_path / "fd.dbc")
    assert (tmp_path / "fd.dbc").read_text() == results_dbc(base_id=0x600, fd=True)
    assert db.get_message_by_name("CP_Cyl2_Figures0").frame_id == 0x600 + 2 * ID_STRIDE
    assert db.get_message_by_name("CP_Cyl2_Figures0").length == 64
    assert main(["results-dbc", "-o", str(tmp_path / "a.dbc")]) == 2  # exists: refused without --overwrite


def test_results_dbc_prints_without_an_output(capsys):
    assert main(["results-dbc"]) == 0
    assert capsys.readouterr().out == shipped_dbc_path().read_text()


def test_results_log_default_name_and_a_raw_file_refused(live, capsys):
    _, _, _, tmp = live
    assert main(["results-log", str(tmp / "run_processed.mcap")]) == 0
    assert (tmp / "run_processed_results.asc").stat().st_size > 0
    assert main(["results-log", str(tmp / "run.mcap"), "-o", str(tmp / "raw.asc")]) == 2
    assert "no per-cycle results (no /derived/cycles messages); it is a raw recording: process it first" \
        in capsys.readouterr().err
    assert not (tmp / "raw.asc").exists()


def test_results_log_of_a_prediction_or_a_file_without_pressure_says_what_to_give(live, capsys):
    """A `crankpress predict` output (its /model/cycles, no /derived/cycles) is not to be processed (the
    advice was `crankpress process PRED.mcap`): the processed recording it was made from is; a file
    processed without cylinder pressure needs a recording with pressure channels."""
    from dataclasses import replace

    from crankpress.recording.recorder import Recorder

    _, _, metrics, tmp = live
    pred = tmp / "run_processed_pred.mcap"
    with Recorder(pred, {"prediction": {"model": "m.json"}}) as rec:
        rec.write(replace(metrics[0], source="RAGD"), "/model/cycles")
    assert main(["results-log", str(pred), "-o", str(tmp / "pred.asc")]) == 2
    err = capsys.readouterr().err
    assert "it is a `crankpress predict` output: give the processed recording it was made from" in err
    assert "crankpress process" not in err and not (tmp / "pred.asc").exists()
    bare = tmp / "kinematics_only.mcap"
    with Recorder(bare, {}) as rec:
        rec.write(metrics[0], "/derived/other")  # a /derived/ topic, no /derived/cycles
    assert main(["results-log", str(bare), "-o", str(tmp / "bare.asc")]) == 2
    assert "it was processed without cylinder pressure" in capsys.readouterr().err


def test_results_dbc_without_cantools_says_what_to_install(tmp_path, capsys, monkeypatch):
    """cantools absent (an import that fails, as without the dbc extra): one line naming the extra."""
    import sys

    monkeypatch.setitem(sys.modules, "cantools", None)
    assert main(["results-dbc", "-o", str(tmp_path / "a.dbc")]) == 2
    err = capsys.readouterr().err.strip()
    assert err == "error: writing a DBC needs cantools; install it with pip install 'crankpress[dbc]'", err
    assert not (tmp_path / "a.dbc").exists()


def test_process_replays_the_results_at_their_times(live):
    """``process --results-can``: the same frames as the live run, the cycles spread over the recording's time."""
    _, frames, metrics, tmp = live
    channel = f"replay{len(frames)}"
    with can.Bus(interface="virtual", channel=channel) as rx:
        assert main(["process", str(tmp / "run.mcap"), "-o", str(tmp / "replayed.mcap"), "-q", "--overwrite",
                     "--results-can", f"virtual:{channel}"]) == 0
        got = []
        while (msg := rx.recv(timeout=0.2)) is not None:
            got.append(msg)
    assert [(m.arbitration_id, bytes(m.data)) for m in got] == [(f.arbitration_id, bytes(f.data)) for f in frames]
    span_s = max(b.time_s for b in metrics) - min(b.time_s for b in metrics)
    figure_times = [m.timestamp for m in got if m.arbitration_id != DEFAULT_BASE_ID]
    assert figure_times[-1] - figure_times[0] == pytest.approx(span_s, abs=0.1)


def test_process_refuses_a_bus_that_fails_before_processing(live, capsys):
    _, _, _, tmp = live
    out = tmp / "never.mcap"
    assert main(["process", str(tmp / "run.mcap"), "-o", str(out), "-q", "--results-can", "socketcan:nosuch_can9"]) == 2
    assert capsys.readouterr().err.strip().splitlines()[-1].startswith(
        "error: --results-can socketcan:nosuch_can9: cannot open the bus")
    assert not out.exists()
