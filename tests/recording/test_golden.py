"""The committed golden recording (format version 1) still reads, value for value."""

import json
from pathlib import Path

from helpers.golden import digest

from crankpress.recording.reader import open_recording

GOLDEN = Path(__file__).resolve().parents[2] / "recordings" / "golden" / "sim_v1.mcap"


def test_golden_recording_still_reads():
    expect = json.loads(GOLDEN.with_suffix(".json").read_text())
    rec = open_recording(GOLDEN)
    assert rec.complete and rec.format_version == expect["format_version"] == 1
    assert sorted(rec.metadata) == expect["metadata_sections"]
    assert rec.metadata["test_point"] == expect["test_point"]
    fields = {t: v["fields"] for t, v in expect["topics"].items()}
    assert digest(rec, fields) == expect["topics"]


def test_golden_recording_decodes_to_physics():
    rec = open_recording(GOLDEN)
    cycles = rec.blocks("/truth/cycles")
    assert len(cycles) >= 12 and all(10 < c.pmax_bar < 25 for c in cycles)
    adc = rec.blocks("/raw/adc")[0]
    assert adc.sample_rate_hz == 20e3 and adc.channels[3].name == "p_man"
    p_man = adc.values("p_man")
    assert 0.3 < p_man.mean() < 0.5  # absolute manifold pressure, bar
