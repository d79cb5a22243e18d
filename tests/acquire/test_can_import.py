"""CAN log import (.blf, .asc, candump .log, .trc, python-can .csv) gives the same blocks as the live path."""

import can
import numpy as np
import pytest
from helpers.can_logs import CLASSIC, FD, assert_blocks_equal, ecu, fault_totals, of, teeth_of

from crankpress.acquire.can_import import PYTHON_CAN_CSV_HEADER, CanLogSource
from crankpress.acquire.can_source import CanToothSource
from crankpress.acquire.sim.ecu import inject_faults
from crankpress.acquire.sources import SourceError
from crankpress.cli import main
from crankpress.recording.blocks import ToothBlock

WRITERS = {".blf": can.BLFWriter, ".asc": can.ASCWriter, ".log": can.CanutilsLogWriter,
           ".trc": can.TRCWriter, ".csv": can.CSVWriter}


def _write(path, frames):
    w = WRITERS[path.suffix](str(path))
    for m in frames:
        w.on_message_received(m)
    w.stop()


def _live_blocks(frames, layout, channel):
    src = CanToothSource("virtual", channel, layout=layout, idle_timeout_s=0.3)
    tx = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
    try:
        for m in frames:
            tx.send(m)
        with src:
            return list(src.blocks())
    finally:
        tx.shutdown()


def _import(path, layout, channel):
    return list(CanLogSource(path, layout=layout, bus_channel=channel).blocks())


@pytest.fixture(scope="module")
def faulty():
    frames, expected = inject_faults(ecu(False).frames(), tooth_id=CLASSIC.tooth_id,
                                     n_drop=2, n_duplicate=2, n_swap=2, seed=5)
    return frames, expected, _live_blocks(frames, CLASSIC, "imp")


@pytest.mark.parametrize("suffix", [".blf", ".asc", ".log", ".trc", ".csv"])
def test_log_import_equals_live(tmp_path, faulty, suffix):
    frames, expected, live = faulty
    path = tmp_path / f"ecu{suffix}"
    _write(path, frames)
    got = _import(path, CLASSIC, "imp")
    assert_blocks_equal(live, got)
    assert {k: fault_totals(got)[k] for k in expected} == expected


@pytest.mark.parametrize("suffix", [".blf", ".asc", ".log"])
def test_fd_log_import_equals_live(tmp_path, suffix):
    frames = ecu(True).frames()
    live = _live_blocks(frames, FD, "impfd")
    path = tmp_path / f"ecu_fd{suffix}"
    _write(path, frames)
    assert_blocks_equal(live, _import(path, FD, "impfd"))


def _vehicle_traffic(frames, n_ids=300, seed=0):
    """The ECU's frames buried in traffic of ``n_ids`` other identifiers."""
    rng = np.random.default_rng(seed)
    ids = rng.choice(np.setdiff1d(np.arange(0x700), [0x3A0, 0x3A1]), n_ids, replace=False)
    t0, t1 = frames[0].timestamp, frames[-1].timestamp
    n = 8 * len(frames)
    times = np.sort(rng.uniform(t0 - 0.01, t1, n))
    other = [can.Message(timestamp=float(t), arbitration_id=int(rng.choice(ids)),
                         is_extended_id=False, data=rng.integers(0, 256, 8, dtype=np.uint8).tobytes())
             for t in times]
    other += [can.Message(timestamp=float(t0 + 0.001), arbitration_id=0x3A0, is_extended_id=True,
                          data=bytes(8))]  # same number, 29-bit: another frame altogether
    merged = sorted(frames + other, key=lambda m: m.timestamp)
    return merged, len(other)


def test_log_with_many_unrelated_ids_imports_cleanly(tmp_path):
    frames = ecu(False).frames()
    merged, n_other = _vehicle_traffic(frames)
    path = tmp_path / "vehicle.blf"
    _write(path, merged)
    src = CanLogSource(path, layout=CLASSIC, bus_channel="imp")
    got = list(src.blocks())
    assert src.decoder.counts["ignored_frames"] == n_other
    assert_blocks_equal(_import(_write_and(tmp_path / "clean.blf", frames), CLASSIC, "imp"), got)
    idx, _, _ = teeth_of(got)
    assert np.array_equal(idx, np.arange(ecu(False).t_s.size))
    assert set(fault_totals(got)) == {"timer_wrap"}


def _write_and(path, frames):
    _write(path, frames)
    return path


def test_cli_import_can_log(tmp_path, capsys):
    path = _write_and(tmp_path / "ecu.asc", ecu(False).frames())
    out = tmp_path / "ecu.mcap"
    assert main(["import", str(path), "-o", str(out), "-q"]) == 0
    text = capsys.readouterr().out
    assert "ToothBlock" in text and "timer_wrap=" in text
    from crankpress.recording.reader import open_recording

    rec = open_recording(out)
    assert sum(len(b) for b in rec.blocks("/raw/teeth/crank")) == ecu(False).t_s.size
    assert rec.metadata["can"]["layout"]["tooth_id"] == 0x3A0
    assert main(["import", str(path), "-o", str(out), "-q"]) == 2  # never overwritten


def test_cli_imports_a_python_can_csv_log_without_a_mapping(tmp_path, capsys):
    """A .csv whose first line is python-can's CSV header is a CAN log (read by can.CSVReader), not a
    text table that needs --map: every tooth of the ECU arrives, as from the same frames in an .asc."""
    frames = ecu(False).frames()
    csv_log, asc_log = _write_and(tmp_path / "ecu.csv", frames), _write_and(tmp_path / "ecu.asc", frames)
    assert csv_log.read_text().splitlines()[0] == PYTHON_CAN_CSV_HEADER
    out_csv, out_asc = tmp_path / "ecu_csv.mcap", tmp_path / "ecu_asc.mcap"
    assert main(["import", str(csv_log), "-o", str(out_csv), "-q"]) == 0
    assert main(["import", str(asc_log), "-o", str(out_asc), "-q"]) == 0
    assert "CAN: 1442 stream frames" in capsys.readouterr().out
    from crankpress.recording.reader import open_recording

    got, want = (list(open_recording(p).blocks("/raw/teeth/crank")) for p in (out_csv, out_asc))
    assert sum(len(b) for b in got) == ecu(False).t_s.size
    assert_blocks_equal(want, got)
    table = tmp_path / "table.csv"  # any other .csv stays a text table of the csv source
    table.write_text("time_s,p_cyl1\n0.0,1.0\n")
    assert main(["import", str(table), "-o", str(tmp_path / "t.mcap"), "-q"]) == 2
    assert f"its first line {PYTHON_CAN_CSV_HEADER!r}, is read without one); pass --map" in capsys.readouterr().err


def test_log_without_the_stream_is_a_clear_error(tmp_path):
    path = _write_and(tmp_path / "other.log",
                      [can.Message(timestamp=1.0, arbitration_id=0x100, is_extended_id=False, data=b"\x01")])
    with pytest.raises(SourceError, match="no frame with id 0x3A0"):
        list(CanLogSource(path).blocks())
    with pytest.raises(SourceError, match="no such file"):
        list(CanLogSource(tmp_path / "missing.blf").blocks())


def test_tooth_frames_without_status_need_timer_hz():
    frames = [m for m in ecu(False).frames() if m.arbitration_id == CLASSIC.tooth_id]
    from crankpress.acquire.can_stream import ToothStreamDecoder

    dec = ToothStreamDecoder(CLASSIC)
    for m in frames:
        dec.feed_message(m)
    with pytest.raises(SourceError, match="pass --timer-hz"):
        dec.finish()
    dec = ToothStreamDecoder(CLASSIC, timer_hz=10e6)
    out = []
    for m in frames:
        out += dec.feed_message(m)
    out += dec.finish()
    assert sum(len(b) for b in of(out, ToothBlock)) == ecu(False).t_s.size
    assert of(out, ToothBlock)[0].teeth == 0  # unknown without a status frame: stated as 0


@pytest.fixture(scope="module")
def full_logs(tmp_path_factory):
    d = tmp_path_factory.mktemp("logs")
    return {suffix: _write_and(d / f"full{suffix}", ecu(False).frames()) for suffix in WRITERS}


@pytest.mark.parametrize("suffix", [".blf", ".asc", ".log", ".trc", ".csv"])
def test_a_log_cut_in_half_is_imported_with_a_warning_naming_frames_and_byte(tmp_path, capsys, full_logs, suffix):
    data = full_logs[suffix].read_bytes()
    cut = tmp_path / f"half{suffix}"
    cut.write_bytes(data[: len(data) // 2 + 3])  # inside a frame line / a container
    out = tmp_path / "half.mcap"
    assert main(["import", str(cut), "-o", str(out), "-q"]) == 0
    text = capsys.readouterr().out
    src = CanLogSource(cut)
    n = src.frames_read
    assert 0.45 * 1442 < n < 0.55 * 1442
    end = src.log_end
    if suffix == ".blf":  # the file is what is left: it ends at its own size
        assert end["ends_at_byte"] == end["file_bytes"] == len(data) // 2 + 3
    else:  # the line cut off is not read: it ends after the last whole line
        assert end["ends_at_byte"] == data.rfind(b"\n", 0, len(data) // 2 + 3) + 1
    assert (f"warning: half{suffix} ends early, at byte {end['ends_at_byte']} of {len(data) // 2 + 3} (") in text
    assert f"{n} frames read, what was logged after that is missing" in text
    from crankpress.recording.reader import open_recording

    stored = open_recording(out).metadata["can"]["log_ends_early"]
    assert stored == {**end, "frames_read": n}
    got = list(CanLogSource(cut).blocks())
    assert fault_totals(got).get("bad_frame", 0) == 0  # a part of a frame line is not read as a frame


@pytest.mark.parametrize("suffix", [".blf", ".asc", ".log", ".trc", ".csv"])
def test_a_complete_log_has_no_warning(full_logs, suffix):
    src = CanLogSource(full_logs[suffix])
    assert src.log_end is None and src.notes() == [] and "log_ends_early" not in src.metadata()["can"]
    assert src.frames_read == 1442


def test_an_asc_log_cut_at_a_line_end_is_noted_by_its_missing_end_line(tmp_path, full_logs):
    lines = full_logs[".asc"].read_text().splitlines(keepends=True)
    cut = tmp_path / "cut.asc"
    cut.write_text("".join(lines[: len(lines) // 2]))
    src = CanLogSource(cut)
    assert src.log_end["ends_at_byte"] == cut.stat().st_size
    assert "no closing 'End TriggerBlock' line" in src.notes()[0]


@pytest.mark.parametrize("suffix, damage", [(".log", lambda ln: ln + " extra"), (".log", lambda ln: ln.split()[0]),
                                            (".trc", lambda ln: ln.rsplit(" ", 3)[0] + " zz"),
                                            (".csv", lambda ln: ln.rsplit(",", 1)[0])])
def test_a_malformed_frame_line_is_an_error_naming_the_line(tmp_path, full_logs, suffix, damage):
    lines = full_logs[suffix].read_text().splitlines()
    k = next(i for i, ln in enumerate(lines) if ln.strip() and not ln.startswith(";")) + 10  # a frame line
    lines[k] = damage(lines[k])
    bad = tmp_path / f"bad{suffix}"
    bad.write_text("\n".join(lines) + "\n")
    with pytest.raises(SourceError,
                       match=rf"bad\{suffix}: line {k + 1} \('.*'\).* not a frame line of a \{suffix} log"):
        list(CanLogSource(bad).blocks())
