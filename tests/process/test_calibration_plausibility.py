"""`process --encoder` refuses a table that does not belong to the recording's encoder."""

import numpy as np
import pytest

from crankpress.acquire.capture import record
from crankpress.acquire.sim.config import SimConfig
from crankpress.acquire.sim.testbed import SimTestBed
from crankpress.cli import main
from crankpress.process.calibration import (
    MAX_PLAUSIBLE_ACCELERATION_RATIO,
    CalibrationError,
    EncoderCalibration,
    acceleration_ratio,
    check_against_recording,
)
from crankpress.recording import blocks as B

# a non-default encoder and engine, with counter jitter
CFG = SimConfig().replace(encoder={"seed": 77, "error_rms_deg": 0.02}, counters={"jitter_ns": 30.0},
                          engine={"bore_m": 0.0719, "stroke_m": 0.082, "conrod_m": 0.1375})


@pytest.fixture(scope="module")
def bed_blocks():
    bed = SimTestBed(CFG, speed_rpm=1800, load_nm=15, cycles=8, seed=4)
    return bed, [b for b in bed.blocks() if isinstance(b, B.CounterBlock)]


def _table(mark_deg):
    return EncoderCalibration(mark_deg=np.asarray(mark_deg, dtype=np.float64), source="test")


@pytest.mark.slow
def test_right_table_smooths_wrong_tables_roughen(bed_blocks):
    bed, blocks = bed_blocks
    nominal = np.arange(360.0)
    right, n = acceleration_ratio(_table(bed.mark_deg), blocks)
    assert n >= 10 and right < 0.2  # the pattern dominates the nominal-spacing acceleration
    for seed in (1, 475):  # tables of other encoders (the default one among them)
        other = SimTestBed(SimConfig().replace(encoder={"seed": seed, "error_rms_deg": 0.02}), cycles=1).mark_deg
        ratio, _ = acceleration_ratio(_table(other), blocks)
        assert ratio > MAX_PLAUSIBLE_ACCELERATION_RATIO
        with pytest.raises(CalibrationError, match="another encoder"):
            check_against_recording(_table(other), blocks, "other.json")
    rotated = np.roll(bed.mark_deg - nominal, 90) + nominal  # this encoder remounted a quarter turn off
    assert acceleration_ratio(_table(rotated), blocks)[0] > MAX_PLAUSIBLE_ACCELERATION_RATIO
    assert check_against_recording(_table(bed.mark_deg), blocks, "right.json") == pytest.approx(right)


@pytest.mark.slow
def test_process_refuses_the_table_of_another_encoder(tmp_path, capsys):
    raw = tmp_path / "run.mcap"
    record(SimTestBed(CFG, cycles=4, seed=2), raw, progress=False)
    other = SimTestBed(cycles=1).mark_deg  # the default encoder's pattern
    _table(other).save(tmp_path / "other.json")
    _table(SimTestBed(CFG, cycles=1).mark_deg).save(tmp_path / "right.json")
    assert main(["process", str(raw), "--encoder", str(tmp_path / "other.json"), "-o", str(tmp_path / "p.mcap")]) == 2
    err = capsys.readouterr().err
    assert "other.json" in err and "larger (RMS) than with nominal spacing" in err
    assert not (tmp_path / "p.mcap").exists()
    assert main(["process", str(raw), "--encoder", str(tmp_path / "right.json"), "-o", str(tmp_path / "p.mcap"),
                 "-q"]) == 0


@pytest.mark.parametrize(("change", "match"), [
    (lambda d: d.update(tooth_deg=d["tooth_deg"][:-1]), "57 tooth angles; a 60-2 wheel has 58"),
    (lambda d: d["tooth_deg"].__setitem__(7, float("nan")), "non-finite"),
    (lambda d: d["tooth_deg"].__setitem__(20, d["tooth_deg"][20] + 2.0), "tooth 20 is 2 deg from its nominal"),
    (lambda d: d.update(teeth="60"), "teeth is '60'"),
    (lambda d: d.update(teeth=36, missing=1), "58 tooth angles; a 36-1 wheel has 35"),
    (lambda d: d.pop("tooth_deg"), "tooth_deg must be a list"),
])
def test_tooth_tables_are_checked_before_use(change, match):
    import json

    from crankpress.process.tooth_calibration import ToothCalibration

    rng = np.random.default_rng(3)
    good = ToothCalibration.nominal(60, 2)
    good = ToothCalibration(good.tooth_deg + rng.normal(0, 0.1, 58) * np.r_[0, np.ones(57)], 60, 2, good.method,
                            source="learned")
    d = json.loads(good.to_json())
    back = ToothCalibration.from_json(json.dumps(d), "t.json")
    np.testing.assert_array_equal(back.tooth_deg, good.tooth_deg)
    if d.get("tooth_deg") is not None:
        d["tooth_deg"] = list(d["tooth_deg"])
    change(d)
    with pytest.raises(CalibrationError, match=match):
        ToothCalibration.from_json(json.dumps(d), "t.json")
