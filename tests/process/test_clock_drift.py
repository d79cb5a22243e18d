"""An ADC whose sample clock runs off the rate it states (a rate entered wrong, two DAQ devices on
unsynchronised crystals: tens of ppm) puts the pressure later and later on the crank: 50 ppm moved the
angle of Pmax 4.3 deg in 10 s at 1500 rpm and net IMEP 23 % by the end (12 % on average), with Pmax
right and no word said. ``process`` compares the fired-cycle TDC of the first engine cycles with that of
the last and says how many ppm the clock is off, and ``--adc-clock-ppm`` processes the samples on the
counters' clock; a recording without the error says nothing (against the simulator's truth and its
``adc.clock_error_ppm``). At 1000 ppm (90 deg by the end) the last cycles lie beyond the fit's search
range: they are fitted again where their peaks have moved to (it had said nothing, net IMEP 132 % off)."""

from __future__ import annotations

import re

import numpy as np
import pytest

from crankpress.acquire.capture import record
from crankpress.acquire.sim.config import SimConfig
from crankpress.acquire.sim.testbed import SimTestBed
from crankpress.process.offline import process_file
from crankpress.recording import blocks as B
from crankpress.recording.info import RecordingInfo
from crankpress.recording.reader import open_recording

FOUR = {"engine": {"bore_m": 0.0805, "stroke_m": 0.0882, "conrod_m": 0.1436, "compression_ratio": 10.3,
                   "n_cylinders": 4, "firing_tdc_deg": (0.0, 540.0, 180.0, 360.0)},
        "crank_train": {"j0_kg_m2": 0.14}, "adc": {"channels": ("p_cyl1", "p_cyl2", "p_cyl3", "p_cyl4", "p_man")}}


def _theta_errors_deg(raw, derived) -> np.ndarray:
    """Angle-of-Pmax error of every cylinder-cycle against the truth, in time order (deg)."""
    truth = {(b.cycle, b.cylinder): b for _, _, b in open_recording(raw).iter_messages(["/truth/cycles"])
             if isinstance(b, B.TruthCycle)}
    got = [b for _, _, b in open_recording(derived).iter_messages(["/derived/cycles"])]
    pairs = [(b, truth[(b.cycle, b.cylinder)]) for b in got if (b.cycle, b.cylinder) in truth]
    assert len(pairs) >= 0.9 * len(got)
    return np.array([b.theta_pmax_deg - t.theta_pmax_deg for b, t in pairs])


@pytest.mark.parametrize(("engine", "rpm", "ppm"), [({}, 1500.0, 0.0), ({}, 1500.0, 50.0), (FOUR, 3000.0, -30.0),
                                                    ({}, 1500.0, 1000.0)],
                         ids=["3cyl-exact", "3cyl-50ppm-fast", "4cyl-30ppm-slow", "3cyl-1000ppm-beyond-the-fit"])
def test_a_drifting_adc_clock_is_measured_and_named(tmp_path, engine, rpm, ppm):
    cfg = SimConfig().replace(**engine) if engine else SimConfig()
    cfg = cfg.replace(adc={**engine.get("adc", {}), "clock_error_ppm": ppm})
    raw, out = tmp_path / "raw.mcap", tmp_path / "out.mcap"
    record(SimTestBed(cfg, speed_rpm=rpm, load_nm=15.0, cycles=130, seed=4), raw, progress=False)
    summary = process_file(raw, out)
    drift = [w for w in summary.warnings if "drifts against the crank" in w]
    err = _theta_errors_deg(raw, out)
    late = err[-20:].mean() - err[:20].mean()  # how far the angle of Pmax moved over the recording
    if ppm == 0.0:
        assert drift == []
        assert abs(late) < 0.5
        return
    turned_deg = 130 * 720.0
    assert abs(late) > 0.5 * 1e-6 * abs(ppm) * turned_deg  # the figures really drift (4 deg at 50 ppm)
    assert len(drift) == 1, summary.warnings
    found = re.search(r"ran (\d+) ppm (fast|slow)", drift[0].replace("\n", " "))
    assert found is not None, drift[0]
    assert found.group(2) == ("fast" if ppm > 0 else "slow")
    measured_ppm = float(found.group(1)) * (1 if found.group(2) == "fast" else -1)
    assert measured_ppm == pytest.approx(ppm, rel=0.15)
    # processed again with the clock the warning names, the figures stay on the crank
    again = tmp_path / "again.mcap"
    assert f"--adc-clock-ppm {measured_ppm:+.0f}" in drift[0].replace("\n", " ")
    summary = process_file(raw, again, adc_clock_ppm=measured_ppm)
    assert [w for w in summary.warnings if "drifts against the crank" in w] == []
    err = _theta_errors_deg(raw, again)
    assert abs(err[-20:].mean() - err[:20].mean()) < 0.15 * abs(late)
    assert RecordingInfo.from_recording(open_recording(again)).provenance["adc_clock_ppm"] == measured_ppm
    # half of it applied: the warning names the total, not the rest
    half = tmp_path / "half.mcap"
    rest = [w for w in process_file(raw, half, adc_clock_ppm=measured_ppm / 2).warnings if "drifts" in w]
    assert len(rest) == 1 and f"(with --adc-clock-ppm {measured_ppm / 2:+g} applied)" in rest[0]
    total = re.search(r"ran (\d+) ppm (fast|slow)", rest[0].replace("\n", " "))
    assert total is not None and float(total.group(1)) * (1 if total.group(2) == "fast" else -1) == pytest.approx(
        ppm, rel=0.15)


def test_the_adc_clock_option_of_process_and_tdc(tmp_path, capsys):
    """``process --adc-clock-ppm`` reaches the chain (stored in the derived file's provenance); a value no
    crystal is off by is refused by ``process`` and ``tdc`` before anything is written, naming the limit."""
    from crankpress.cli import main

    raw, out = tmp_path / "raw.mcap", tmp_path / "out.mcap"
    cfg = SimConfig().replace(adc={"clock_error_ppm": 40.0})
    record(SimTestBed(cfg, speed_rpm=1500.0, load_nm=15.0, cycles=40, seed=2), raw, progress=False)
    assert main(["process", str(raw), "--adc-clock-ppm", "40", "-o", str(out), "-q"]) == 0
    assert RecordingInfo.from_recording(open_recording(out)).provenance["adc_clock_ppm"] == 40.0
    assert "drifts against the crank" not in capsys.readouterr().out
    for command in (["process", str(raw), "-o", str(tmp_path / "x.mcap")], ["tdc", str(raw), "--fired"]):
        assert main([*command, "--adc-clock-ppm", "20000", "-q"]) != 0
        assert "at most 10000 ppm" in capsys.readouterr().err
    assert not (tmp_path / "x.mcap").exists()


@pytest.mark.parametrize("ppm", [0.0, 60.0], ids=["exact", "60ppm-fast"])
def test_tdc_fired_says_the_clock_drifts(tmp_path, capsys, ppm):
    """``tdc --fired`` takes the median offset over the whole record: with a drifting ADC clock that is the
    middle cycles' TDC, and the first and last lie degrees from it. It said nothing and wrote the median
    (a four-cylinder's ADC 100 ppm fast, 60 cycles at 1000 rpm: 2.2 deg off); it now warns as ``process``
    does, naming the ppm, and measured again with that ``--adc-clock-ppm`` the offset is the truth's."""
    from crankpress.cli import main

    raw = tmp_path / "raw.mcap"
    cfg = SimConfig().replace(encoder={"index_angle_deg": 7.5}, adc={"clock_error_ppm": ppm})
    record(SimTestBed(cfg, speed_rpm=1500.0, load_nm=15.0, cycles=90, seed=6), raw, progress=False)
    assert main(["tdc", str(raw), "--fired", "-q"]) == 0
    out = " ".join(capsys.readouterr().out.split())  # as read, the lines wrapped to 100 characters
    est = float(re.search(r"median ([-+0-9.]+) deg, spread", out).group(1))
    found = re.search(r"drifts against the crank.* ran (\d+) ppm (fast|slow)", out)
    if ppm == 0.0:
        assert found is None and abs(est - 7.5) < 0.5, out
        return
    assert found is not None and found.group(2) == "fast", out
    assert float(found.group(1)) == pytest.approx(ppm, rel=0.15)
    assert "median over the drift" in out and abs(est - 7.5) > 1.0  # the median really is off
    assert main(["tdc", str(raw), "--fired", "-q", "--adc-clock-ppm", found.group(1)]) == 0
    out = " ".join(capsys.readouterr().out.split())
    assert "drifts against the crank" not in out
    assert abs(float(re.search(r"median ([-+0-9.]+) deg, spread", out).group(1)) - 7.5) < 0.5
