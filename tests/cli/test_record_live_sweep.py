"""What a sweep of live recording found (``record``, ``record --process``, the CAN tooth stream on
python-can's ``virtual`` bus), on engines other than the simulator's default: four cylinders firing
1-3-4-2, 60-2 and 36-2-1 wheels with odd first-tooth angles, 2500-5200 rpm.

* ``record --process`` of a recording too short for a cycle kept a ``_processed.mcap`` without a cycle
  and said nothing, where ``process`` of the same raw file says "no usable cycle" and keeps no file;
* its summary and its derived file left out the warnings of the whole run that ``process`` prints and
  stores (the firing TDC never decided, the cycle phase not known);
* it said nothing of a missing calibration (``process`` warns);
* a CAN stream whose tooth times contradict ``--crank-wheel`` ended as "received nothing ... check that
  the source is connected and sending", and a bus carrying other identifiers only did not name them;
* an output whose folder could not be made (a file in its way) named the command's input as the culprit.
"""

from __future__ import annotations

import re
import threading
import time
from pathlib import Path

import can
import pytest
from helpers.can_logs import CLASSIC

from crankpress.acquire.can_source import CanToothSource
from crankpress.acquire.capture import NothingReceived, record
from crankpress.acquire.sim.config import SimConfig
from crankpress.acquire.sim.ecu import SimEcu, ToothWheelConfig, constant_speed_tooth_times
from crankpress.cli import main
from crankpress.recording.info import WARNINGS_SECTION
from crankpress.recording.reader import open_recording
from crankpress.wheel import Wheel

FOUR = {"engine": {"bore_m": 0.081, "stroke_m": 0.0776, "conrod_m": 0.140, "compression_ratio": 11.5,
                   "n_cylinders": 4, "firing_tdc_deg": (0.0, 540.0, 180.0, 360.0)}}


def _bed(path: Path) -> Path:
    cfg = SimConfig().replace(**FOUR, adc={"channels": ("p_cyl1", "p_cyl2", "p_cyl3", "p_cyl4")},
                              encoder={"index_angle_deg": 143.7})
    path.write_text(cfg.to_toml())
    return path


@pytest.mark.slow
def test_live_processing_of_a_recording_without_a_cycle_keeps_no_empty_derived_file(tmp_path, capsys):
    """One engine cycle at 2500 rpm: no cylinder-cycle lies whole in the record. The recording is kept
    (status 0), the derived file is not, and the summary says why in the words of `process`, whose run on
    the same raw file gives the same verdict."""
    bed = _bed(tmp_path / "bed.toml")
    out = tmp_path / "one.mcap"
    assert main(["record", "--config", str(bed), "--rpm", "2500", "--cycles", "1", "--process", "-q",
                 "-o", str(out)]) == 0
    said = capsys.readouterr().out
    assert out.exists() and not (tmp_path / "one_processed.mcap").exists()
    assert f"({tmp_path / 'one_processed.mcap'} not kept)" in said
    assert "warning: the firing TDC was never decided" in said
    assert "no usable cycle (no complete cycle; the firing TDC was never decided" in " ".join(said.split())
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bed.toml", "one.mcap"]
    assert main(["process", str(out), "-q", "-o", str(tmp_path / "off.mcap")]) == 1
    assert "no usable cycle (no complete cycle; the firing TDC was never decided" in capsys.readouterr().err
    # two cycles give four cylinder-cycles: the derived file is kept, as `process` keeps its own
    two = tmp_path / "two.mcap"
    assert main(["record", "--config", str(bed), "--rpm", "2500", "--cycles", "2", "--process", "-q",
                 "-o", str(two)]) == 0
    assert "no usable cycle" not in capsys.readouterr().out
    derived = open_recording(tmp_path / "two_processed.mcap")
    assert len(derived.blocks("/derived/cycles")) == 4


@pytest.mark.slow
def test_live_processing_prints_and_stores_the_warnings_process_gives(tmp_path, capsys):
    """A 60-2 wheel streamed on CAN (no pressure, no cam) at 5200 rpm, tooth 0 at 131 deg: the cycle phase
    is not known. `record --process` printed no warning and stored `warnings: []`; it now prints and
    stores what `process` of the same raw file prints and stores, and says the teeth are uncalibrated."""
    bed = _bed(tmp_path / "bed.toml")
    out = tmp_path / "wheel.mcap"
    assert main(["record", "--source", "sim-teeth", "--can", "--config", str(bed), "--crank-wheel", "60-2",
                 "--first-tooth-deg", "131", "--rpm", "5200", "--cycles", "30", "--process", "-q",
                 "-o", str(out)]) == 0
    live_said = capsys.readouterr().out
    assert "warning: no --tooth-calibration: the teeth are taken as exactly one pitch apart" in live_said
    assert main(["process", str(out), "-q", "-o", str(tmp_path / "off.mcap")]) == 0
    off_said = capsys.readouterr().out
    live = open_recording(tmp_path / "wheel_processed.mcap").metadata[WARNINGS_SECTION]
    off = open_recording(tmp_path / "off.mcap").metadata[WARNINGS_SECTION]
    assert live == off and len(live) == 1 and live[0].startswith("the cycle phase is not known")
    line = " ".join(f"warning: {live[0]}".split())
    assert line in " ".join(live_said.split()) and line in " ".join(off_said.split())


def test_live_processing_without_an_encoder_table_says_so(tmp_path, capsys):
    assert main(["record", "--cycles", "2", "--process", "-q", "-o", str(tmp_path / "x.mcap")]) == 0
    assert "warning: no --encoder calibration: the marks are taken as exactly 1 deg apart" in capsys.readouterr().out


def _wheel_frames(pattern: str, rpm: float, first_deg: float, revolutions: int = 12) -> list:
    wheel = ToothWheelConfig(pattern=pattern, first_tooth_deg=first_deg)
    t, pos = constant_speed_tooth_times(rpm, revolutions, wheel)
    return SimEcu(t, pos, wheel=wheel).frames()


def test_a_stream_contradicting_the_stated_wheel_is_not_called_silence(tmp_path):
    """The tooth times of a 36-2-1 wheel (first tooth at -17.5 deg, 3000 rpm) with 36-1 stated: the bus
    sends, so the error says what to state, not to check the connection."""
    frames = _wheel_frames("36-2-1", 3000.0, -17.5)
    src = CanToothSource("virtual", "sweep-wheel", layout=CLASSIC, idle_timeout_s=0.3, crank_wheel="36-1")
    tx = can.Bus(interface="virtual", channel="sweep-wheel", preserve_timestamps=True)
    try:
        for m in frames:
            tx.send(m)
        with src, pytest.raises(NothingReceived) as caught:
            record(src, tmp_path / "x.mcap", progress=False, keep_partial_as=tmp_path / "x.incomplete.mcap")
    finally:
        tx.shutdown()
    text = str(caught.value)
    assert text.startswith("nothing recorded in ") and "no file kept" in text
    assert "--crank-wheel states 36-1, the tooth times show 36-2-1" in text and "state --crank-wheel 36-2-1" in text
    assert "connected and sending" not in text and "received nothing" not in text
    assert not list(tmp_path.iterdir())


def test_a_bus_carrying_other_identifiers_names_them(tmp_path):
    """The stream sent on 0x3B0/0x3B1 while 0x3A0/0x3A1 are expected: the bus's filters let none through;
    at the start time-out the source listens to the whole bus and names what it carries."""
    frames = [can.Message(arbitration_id=m.arbitration_id + 0x10, data=m.data, is_extended_id=False)
              for m in _wheel_frames("60-2", 1500.0, 78.0)]
    tx = can.Bus(interface="virtual", channel="sweep-ids")
    stop = threading.Event()

    def send() -> None:
        i = 0
        while not stop.is_set():
            tx.send(frames[i % len(frames)])
            i += 1
            time.sleep(0.002)

    src = CanToothSource("virtual", "sweep-ids", layout=CLASSIC, idle_timeout_s=0.3, start_timeout_s=0.5)
    sender = threading.Thread(target=send, daemon=True)
    sender.start()
    try:
        with src, pytest.raises(NothingReceived) as caught:
            record(src, tmp_path / "x.mcap", progress=False, keep_partial_as=tmp_path / "x.incomplete.mcap")
    finally:
        stop.set()
        sender.join()
        tx.shutdown()
    text = str(caught.value)
    assert "no tooth-stream frame (11-bit ids 0x3A0/0x3A1) within 0.5 s on virtual:sweep-ids" in text
    assert "the bus carries other identifiers (0x3B0, 0x3B1 in " in text and "--tooth-id and --status-id" in text
    assert "connected and sending" not in text
    assert not list(tmp_path.iterdir())


def test_a_silent_bus_still_asks_to_check_the_connection(tmp_path):
    src = CanToothSource("virtual", "sweep-silent", layout=CLASSIC, idle_timeout_s=0.3, start_timeout_s=0.3)
    with src, pytest.raises(NothingReceived, match=r"received nothing in [0-9.]+ s from can virtual:sweep-silent: "
                                                   r"no file kept \(no tooth-stream frame .*\); check that the "
                                                   "source is connected and sending"):
        record(src, tmp_path / "x.mcap", progress=False, keep_partial_as=tmp_path / "x.incomplete.mcap")
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize("under", ["blocker", "blocker/a/b"])
def test_an_output_whose_folder_a_file_blocks_names_the_output(tmp_path, capsys, under):
    """`record --config bed.toml -o blocker/x.mcap` with `blocker` a file: the error named bed.toml (the
    input) and said "blocker: File exists; remove it"; it names the output and the file in its way."""
    bed = _bed(tmp_path / "bed.toml")
    (tmp_path / "blocker").write_text("a file, not a folder")
    out = tmp_path / under / "x.mcap"
    assert main(["record", "--config", str(bed), "--cycles", "2", "-q", "-o", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err == (f"error: {out}: its folder cannot be made: {tmp_path / 'blocker'} is a file, not a folder; "
                   "give the output another folder (or move that file away)")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bed.toml", "blocker"]


@pytest.mark.parametrize("rpm, pattern, duration", [(3000.0, "60-2", 0.25), (800.0, "36-1", 0.3),
                                                    (1700.0, "36-2-1", 0.4)])
def test_a_live_duration_stops_at_its_tooth_time_not_a_block_later(tmp_path, rpm, pattern, duration):
    """`--duration 0.25` of a 60-2 wheel at 3000 rpm recorded 0.32 s: it was measured by the last tooth of
    a block handed on (232 teeth, 0.08 s there, 0.5 s of a 36-1 wheel at 800 rpm). It stops now within the
    frames the reorder window holds (8 frames of 2 teeth) and the one that crossed it."""
    from helpers.can_logs import teeth_of

    from crankpress.recording.blocks import ToothBlock

    frames = _wheel_frames(pattern, rpm, 78.0, revolutions=int(duration * rpm / 60.0) + 10)  # longer than asked
    channel = f"sweep-duration-{pattern}"
    src = CanToothSource("virtual", channel, layout=CLASSIC, idle_timeout_s=0.3, duration_s=duration)
    tx = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
    try:
        for m in frames:
            tx.send(m)
        with src:
            record(src, tmp_path / "x.mcap", progress=False)
    finally:
        tx.shutdown()
    blocks = [b for _, _, b in open_recording(tmp_path / "x.mcap").iter_messages()]
    _, unwrapped, _ = teeth_of(blocks)
    timer_hz = next(b.timer_hz for b in blocks if isinstance(b, ToothBlock))
    pitch_s = 60.0 / rpm / Wheel.from_pattern(pattern).positions
    last = unwrapped[-1] / timer_hz
    assert duration <= last < duration + 20 * pitch_s * 1.5  # (a gap's interval counted as 1.5 pitches)


def _record_can(tmp_path: Path, frames: list, channel: str, args: list[str]) -> int:
    """`crankpress record --source can` on the virtual bus ``channel`` (in this process: a virtual bus is
    one process's), ``frames`` sent once the recorder's file is open (its bus is then listening)."""
    tx = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)

    def send() -> None:
        deadline = time.monotonic() + 60
        while not list(tmp_path.glob("*.partial")) and time.monotonic() < deadline:
            time.sleep(0.05)
        for m in frames:
            tx.send(m)

    sender = threading.Thread(target=send, daemon=True)
    sender.start()
    try:
        return main(["record", "--source", "can", "--interface", "virtual", "--channel", channel, *args])
    finally:
        sender.join()
        tx.shutdown()


def test_a_bus_that_falls_silent_ends_the_recording_and_says_so(tmp_path, capsys):
    """Half of a 60-2 stream at 2200 rpm, then nothing: the idle time-out ends the recording with what came,
    and the summary says what ended it (it said nothing: a stream that was to go on looked complete)."""
    frames = _wheel_frames("60-2", 2200.0, 45.0, revolutions=40)
    out = tmp_path / "half.mcap"
    assert _record_can(tmp_path, frames[: len(frames) // 2], "sweep-silent-half",
                       ["--idle-timeout", "0.4", "-q", "-o", str(out)]) == 0
    said = capsys.readouterr().out
    seconds = 20 * 60.0 / 2200.0  # the 20 revolutions sent
    found = re.search(r"ended by no frame for 0\.4 s \(--idle-timeout\), ([0-9.]+) s of tooth time after the "
                      r"first tooth", said)
    assert found is not None, said
    assert abs(float(found.group(1)) - seconds) < 0.02


def test_live_processing_says_which_revolutions_it_excluded(tmp_path, capsys):
    """A CAN FD stream of a 36-2-1 wheel at 4500 rpm with three tooth frames lost: `process` of the raw file
    lists the revolutions excluded with the CAN stream's advice; the live summary said nothing of them."""
    from crankpress.acquire.can_frames import FrameLayout
    from crankpress.acquire.sim.ecu import inject_faults

    layout = FrameLayout(fd=True)
    wheel = ToothWheelConfig(pattern="36-2-1", first_tooth_deg=300.0)
    t, pos = constant_speed_tooth_times(4500.0, 60, wheel)
    frames, expected = inject_faults(SimEcu(t, pos, wheel=wheel, layout=layout).frames(),
                                     tooth_id=layout.tooth_id, n_drop=3, seed=5)
    engine = tmp_path / "engine.toml"
    assert main(["engine-config", "-o", str(engine)]) == 0
    out = tmp_path / "fd.mcap"
    assert _record_can(tmp_path, frames, "sweep-excluded", ["--fd", "--idle-timeout", "0.5", "--engine", str(engine),
                                                            "--process", "-q", "-o", str(out)]) == 0
    live = " ".join(capsys.readouterr().out.split())
    assert main(["process", str(out), "--engine", str(engine), "-q", "-o", str(tmp_path / "off.mcap")]) == 0
    off = " ".join(capsys.readouterr().out.split())
    found = re.search(r"(\d+) revolutions? excluded, e\.g\. revolution \d+: \d+ teeth lost \(sequence gap\) "
                      r"\(for a CAN tooth stream, [^)]*\([^)]*\)[^)]*\)", off)
    assert found is not None and 1 <= int(found.group(1)) <= expected["lost_frames"], off
    assert found.group(0) in live
