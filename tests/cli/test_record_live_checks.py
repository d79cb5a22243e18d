"""``record --process`` ran none of the checks ``crankpress process`` makes at the end of a run and did not
apply an ``--engine`` description's ``[sensors]`` scalings: a test-bed engineer recording live with the
pressure channels out of the firing order, a wrong TDC offset, an ADC clock off, or a gain corrected in the
engine file, got figures that ``process`` of the same raw file warns about or corrects. The live path now
takes the same rules from the same functions (``AdcCorrection.correct``, ``end_of_run_warnings``) and prints
the warnings as ``process`` does. In-process (``crankpress.cli.main``), on engines other than the
simulator's default: four cylinders firing 1-3-4-2, tooth wheels 36-2-1 and 60-2, TDC offsets of 30 and
50 deg, other speeds."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from helpers.mcap_files import messages_by_topic

from crankpress.acquire.sim.config import SimConfig
from crankpress.cli import main
from crankpress.recording import blocks as B
from crankpress.recording.reader import open_recording

pytestmark = pytest.mark.slow

#: A four-cylinder engine firing 1-3-4-2 (not the simulator's default three).
FIRING_1342 = (0.0, 540.0, 180.0, 360.0)
FOUR = {"engine": {"bore_m": 0.0805, "stroke_m": 0.0882, "conrod_m": 0.1436, "compression_ratio": 10.3,
                   "n_cylinders": 4, "firing_tdc_deg": FIRING_1342},
        "crank_train": {"j0_kg_m2": 0.14}}
CHANNELS = ("p_cyl1", "p_cyl2", "p_cyl3", "p_cyl4", "p_man")


def _bed(path: Path, *, index_angle_deg: float = 0.0, clock_error_ppm: float = 0.0) -> Path:
    """A simulator configuration of the four-cylinder engine (``record --config``)."""
    cfg = SimConfig().replace(**FOUR, adc={"channels": CHANNELS, "clock_error_ppm": clock_error_ppm},
                              encoder={"index_angle_deg": index_angle_deg})
    path.write_text(cfg.to_toml())
    return path


def _engine(path: Path, *, firing_tdc_deg=FIRING_1342, tdc_offset_deg: float | None, extra: str = "") -> Path:
    """An engine description (``--engine``) of the four-cylinder engine, as a test bed's engineer writes it
    (``tdc_offset_deg`` None: not stated)."""
    e = FOUR["engine"]
    offset = "" if tdc_offset_deg is None else f"tdc_offset_deg = {tdc_offset_deg:g}\n"
    path.write_text(f"[engine]\nbore_mm = {e['bore_m'] * 1e3:g}\nstroke_mm = {e['stroke_m'] * 1e3:g}\n"
                    f"conrod_mm = {e['conrod_m'] * 1e3:g}\ncompression_ratio = {e['compression_ratio']:g}\n"
                    f"cylinders = 4\nfiring_tdc_deg = {list(firing_tdc_deg)}\n{offset}" + extra)
    return path


def _warnings(printed: str) -> list[str]:
    """The ``warning:`` entries of a summary, each with its continuation lines (as printed, wrapped)."""
    found: list[list[str]] = []
    current: list[str] | None = None
    for line in printed.splitlines():
        if line.startswith("  warning: "):
            current = [line]
            found.append(current)
        elif current is not None and line.startswith("    "):
            current.append(line)
        else:  # a line of something else ends the entry
            current = None
    return ["\n".join(w) for w in found]


def _record(capsys, *args: str) -> str:
    capsys.readouterr()
    assert main(["record", *args, "--process", "-q"]) == 0
    return capsys.readouterr().out


def _process(capsys, raw: Path, out: Path, *args: str) -> str:
    capsys.readouterr()
    assert main(["process", str(raw), "-o", str(out), "-q", *args]) == 0
    return capsys.readouterr().out


@pytest.mark.parametrize(("wheel", "rpm", "stated", "what"), [
    # the channels do not peak in the stated firing order (1-2-3-4 stated for 1-3-4-2)
    ("36-2-1", 2400.0, {"firing_tdc_deg": (0.0, 180.0, 360.0, 540.0), "tdc_offset_deg": 50.0},
     "do not peak in the stated firing order"),
    # the stated TDC offset 6 deg off the wheel's (tooth 0 at 50 deg after the firing TDC of cylinder 1)
    ("60-2", 3000.0, {"tdc_offset_deg": 44.0}, "disagrees with the fired-cycle estimate"),
], ids=["channel-order", "tdc-offset"])
def test_live_record_warns_as_process_of_the_same_raw_file(tmp_path, capsys, wheel, rpm, stated, what):
    bed = _bed(tmp_path / "bed.toml")
    engine = _engine(tmp_path / "engine.toml", **stated)
    raw = tmp_path / "run.mcap"
    live = _record(capsys, "--source", "sim-teeth", "--config", str(bed), "--crank-wheel", wheel,
                   "--first-tooth-deg", "50", "--engine", str(engine), "--rpm", f"{rpm:g}", "--load", "20",
                   "--cycles", "40", "--seed", "4", "-o", str(raw))
    offline = _process(capsys, raw, tmp_path / "offline.mcap", "--engine", str(engine))
    want = [w for w in _warnings(offline) if what in w.replace("\n    ", " ")]
    assert len(want) == 1, offline
    assert [w for w in _warnings(live) if what in w.replace("\n    ", " ")] == want, live
    text = want[0].replace("\n    ", " ")
    if "firing order" in what:  # the order the pressures show is the simulated engine's
        assert "firing_tdc_deg of cylinders 1, 2, 3, 4 = [0, 540, 180, 360] matches the pressures" in text
    else:  # the estimate is the truth, 50 deg
        estimate = float(re.search(r"fired-cycle estimate ([-+0-9.]+) deg", text).group(1))
        assert estimate == pytest.approx(50.0, abs=0.5)
    # and the derived files are the same, message for message, and store the same warning
    assert messages_by_topic(tmp_path / "run_processed.mcap")["/derived/cycles"] == \
        messages_by_topic(tmp_path / "offline.mcap")["/derived/cycles"]
    from crankpress.recording.info import RecordingInfo

    stored = RecordingInfo.from_recording(open_recording(tmp_path / "run_processed.mcap")).stored_warnings
    assert [w for w in stored if what in w] == [w for w in RecordingInfo.from_recording(
        open_recording(tmp_path / "offline.mcap")).stored_warnings if what in w] and len(stored) == 1


@pytest.mark.parametrize(("wheel", "first_tooth_deg", "rpm"), [("60-2", 95.0, 1200.0), ("36-2-1", -140.0, 2600.0)])
def test_live_record_without_a_tdc_offset_says_so_and_where_the_fired_cycles_put_it(tmp_path, capsys, wheel,
                                                                                    first_tooth_deg, rpm):
    """Tooth 0 of the wheel 95 (or -140) deg after the firing TDC of cylinder 1, recorded live with an engine
    description that states no offset: the live chain counts from the wheel frame. The summary used to say
    only that the pegged pressure at intake BDC read -18 bar, with the advice to check the compression ratio
    and the channel's gain (the pegging was made at the wrong angles: the advice was wrong). Now the start
    and the end say that the offset is unknown, the end where the fired cycles kept for the checks put the
    TDC (the truth within 1.5 deg) and the ``process`` command that estimates it over the whole recording;
    the intake BDC level is not checked in a frame that is not the cylinders'."""
    bed = _bed(tmp_path / "bed.toml")
    engine = _engine(tmp_path / "engine.toml", tdc_offset_deg=None)
    raw = tmp_path / "run.mcap"
    live = _record(capsys, "--source", "sim-teeth", "--config", str(bed), "--crank-wheel", wheel,
                   "--first-tooth-deg", f"{first_tooth_deg:g}", "--engine", str(engine), "--rpm", f"{rpm:g}",
                   "--load", "15", "--cycles", "40", "--seed", "3", "-o", str(raw))
    assert "warning: no tdc_offset_deg stated: the live figures count from the wheel frame" in live, live
    found = [w.replace("\n    ", " ") for w in _warnings(live) if "no tdc_offset_deg stated" in w]
    assert len(found) == 1, live
    estimate = float(re.search(r"put TDC at about ([-+0-9.]+) deg", found[0]).group(1))
    assert estimate == pytest.approx(first_tooth_deg, abs=1.5)
    assert f"`crankpress process {raw} --engine {engine}` estimates it" in found[0]
    assert "intake BDC" not in live, live
    flags = {m.flags for m in open_recording(tmp_path / "run_processed.mcap").blocks("/derived/cycles")}
    assert flags and all(f & B.CycleFlag.TDC_UNKNOWN for f in flags)


def test_live_record_warns_of_the_adc_clock_as_process(tmp_path, capsys):
    """The simulated ADC's clock runs 40 ppm slow against the counters' (an encoder mounted 30 deg after
    TDC): the live summary says what ``process`` says, with the clock error the simulator has."""
    bed = _bed(tmp_path / "bed.toml", index_angle_deg=30.0, clock_error_ppm=-40.0)
    raw = tmp_path / "run.mcap"
    live = _record(capsys, "--config", str(bed), "--rpm", "1500", "--load", "15", "--cycles", "200", "--seed", "2",
                   "-o", str(raw))
    offline = _process(capsys, raw, tmp_path / "offline.mcap")
    want = [w for w in _warnings(offline) if "drifts against the crank" in w]
    assert len(want) == 1, offline
    assert [w for w in _warnings(live) if "drifts against the crank" in w] == want, live
    text = want[0].replace("\n    ", " ")
    ppm = float(re.search(r"as if the ADC's clock ran (\d+) ppm slow", text).group(1))
    assert ppm == pytest.approx(40.0, abs=4.0)  # the simulated error, to 10 %


def test_live_record_applies_the_engine_files_sensor_scaling_as_process(tmp_path, capsys):
    """``[sensors.p_cyl3] unit_per_volt`` at 1.25 times the recorded gain: live, as ``process --engine``,
    cylinder 3's pressure is scaled by it (the same derived file, message for message, its metadata and
    provenance saying so), the other cylinders not; and the summary says so as ``process`` does."""
    bed = _bed(tmp_path / "bed.toml")
    recorded_upv = SimConfig().pressure_sensor.bar_per_volt
    k = 1.25
    engine = _engine(tmp_path / "engine.toml", tdc_offset_deg=50.0,
                     extra=f"[sensors.p_cyl3]\nunit = \"bar\"\nunit_per_volt = {k * recorded_upv:g}\n")
    raw = tmp_path / "run.mcap"
    live = _record(capsys, "--source", "sim-teeth", "--config", str(bed), "--crank-wheel", "36-2-1",
                   "--first-tooth-deg", "50", "--engine", str(engine), "--rpm", "2000", "--load", "25",
                   "--cycles", "40", "--seed", "9", "-o", str(raw))
    offline = _process(capsys, raw, tmp_path / "offline.mcap", "--engine", str(engine))
    note = f"channel p_cyl3 scaled as --engine {engine} states (unit_per_volt {k * recorded_upv:g}; the " \
           f"recording's: unit_per_volt {recorded_upv:g})"
    assert note in offline.splitlines() and note in live.splitlines(), live
    assert not _warnings(live), live  # a scaled gain moves no peak: nothing to warn of
    derived = tmp_path / "run_processed.mcap"
    got, want = messages_by_topic(derived), messages_by_topic(tmp_path / "offline.mcap")
    for topic in ("/derived/cycles", "/derived/pressure", "/derived/merged"):
        assert len(got[topic]) == len(want[topic]) > 0 and got[topic] == want[topic], topic
    meta = open_recording(derived).metadata
    assert meta["provenance"]["channel_scaling"] == {"p_cyl3": {"unit_per_volt": pytest.approx(k * recorded_upv)}}
    assert next(c for c in meta["sensors"]["adc"]["channels"]
                if c["name"] == "p_cyl3")["unit_per_volt"] == pytest.approx(k * recorded_upv)
    # the raw recording keeps the --engine description it was made with, its [sensors] too: processed
    # without --engine, the same figures as with it
    again = _process(capsys, raw, tmp_path / "again.mcap")
    assert f"channel p_cyl3 scaled as the recording's engine states (unit_per_volt {k * recorded_upv:g}" in again
    assert messages_by_topic(tmp_path / "again.mcap")["/derived/cycles"] == want["/derived/cycles"]
    # against the recording's gain (an --engine without [sensors]): cylinder 3's pegged Pmax is k times its
    # rise above the pegged pressure at intake BDC (two-BDC pegging to the manifold: p_k = k p + (1 - k) p_man),
    # so the manifold pressure that rise implies is an intake's and the same in every cycle; the others are
    # unchanged
    _process(capsys, raw, tmp_path / "plain.mcap", "--engine", str(_engine(tmp_path / "plain.toml",
                                                                           tdc_offset_deg=50.0)))

    def pmax(path: Path) -> dict[tuple[int, int], float]:
        return {(b.cycle, b.cylinder): b.pmax_bar for b in open_recording(path).blocks("/derived/cycles")
                if isinstance(b, B.CycleMetrics) and b.flags == 0}

    scaled, plain = pmax(derived), pmax(tmp_path / "plain.mcap")
    both = sorted(set(scaled) & set(plain))
    assert len(both) > 100
    for key in both:
        if key[1] != 3:
            assert scaled[key] == plain[key], key
    p_man = np.array([(k * plain[c] - scaled[c]) / (k - 1) for c in both if c[1] == 3])
    assert len(p_man) > 30
    assert 0.2 < np.median(p_man) < 1.05 and np.std(p_man) < 0.05, p_man  # the simulator's manifold range


def test_a_scaling_the_recording_cannot_take_is_refused_before_recording(tmp_path, capsys):
    bed = _bed(tmp_path / "bed.toml")
    engine = _engine(tmp_path / "engine.toml", tdc_offset_deg=50.0, extra="[sensors.p_cyl9]\nunit_per_volt = 20.0\n")
    raw = tmp_path / "run.mcap"
    assert main(["record", "--source", "sim-teeth", "--config", str(bed), "--engine", str(engine),
                 "--cycles", "4", "--process", "-q", "-o", str(raw)]) == 2
    err = capsys.readouterr().err
    assert f"[sensors.p_cyl9] of --engine {engine} states a scaling of channel 'p_cyl9', which the recording " \
           "does not have" in err, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bed.toml", "engine.toml"]  # nothing recorded
