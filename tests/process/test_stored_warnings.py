"""The warnings of a whole processing run (a stated TDC offset the fired cycles contradict, an ADC clock
that drifts against the counters', ...) are known only once the chain is through; ``process`` printed
them once and the derived file did not keep them, so ``crankpress info`` of it, a batch run again (its
recordings up to date) and anyone reading the file later never saw them. The derived file now stores
them, in the words ``process`` printed, in the metadata section ``warnings`` written after the data (a
list of strings, ``[]`` for a clean run); the data chunks are those of a file without it, byte for byte.
Against the simulator's truth: its ``adc.clock_error_ppm`` and the encoder index's angle from TDC."""

from __future__ import annotations

import json
import re

import pytest
from mcap.records import Chunk, Metadata
from mcap.stream_reader import StreamReader

from crankpress.acquire.capture import record
from crankpress.acquire.sim.config import SimConfig
from crankpress.acquire.sim.testbed import SimTestBed
from crankpress.cli import main
from crankpress.process.batch import BatchJob, BatchSummary, code_version, format_batch_summary, process_task
from crankpress.process.offline import process_file, warning_lines
from crankpress.recording.info import WARNINGS_SECTION, RecordingInfo, read_info
from crankpress.recording.reader import open_recording

pytestmark = pytest.mark.slow

#: A four-cylinder of another geometry and firing order (1-3-4-2) than the simulator's default three.
FOUR = {"engine": {"bore_m": 0.0805, "stroke_m": 0.0882, "conrod_m": 0.1436, "compression_ratio": 10.3,
                   "n_cylinders": 4, "firing_tdc_deg": (0.0, 540.0, 180.0, 360.0)},
        "crank_train": {"j0_kg_m2": 0.14}}
CHANNELS = ("p_cyl1", "p_cyl2", "p_cyl3", "p_cyl4", "p_man")


def _record(path, *, ppm: float, index_deg: float, rpm: float, cycles: int, seed: int) -> None:
    cfg = SimConfig().replace(**FOUR).replace(adc={"channels": CHANNELS, "clock_error_ppm": ppm},
                                              encoder={"index_angle_deg": index_deg})
    record(SimTestBed(cfg, speed_rpm=rpm, load_nm=15.0, cycles=cycles, seed=seed), path, progress=False)


def _engine_file(path, tdc_offset_deg: float) -> None:
    e = FOUR["engine"]
    path.write_text(f"""[engine]
bore_mm = {e['bore_m'] * 1e3}
stroke_mm = {e['stroke_m'] * 1e3}
conrod_mm = {e['conrod_m'] * 1e3}
compression_ratio = {e['compression_ratio']}
cylinders = 4
firing_tdc_deg = {list(e['firing_tdc_deg'])}
tdc_offset_deg = {tdc_offset_deg}
[encoder]
ppr = 360
""")


def _records(path) -> list:
    with open(path, "rb") as f:
        return list(StreamReader(f, skip_magic=False, emit_chunks=True).records)


@pytest.fixture(scope="module")
def drifting(tmp_path_factory):
    """A recording whose ADC clock runs 80 ppm slow, its index 40 deg after TDC, processed with an engine
    description that states 48 deg."""
    d = tmp_path_factory.mktemp("drift")
    raw, out, engine = d / "raw.mcap", d / "raw_processed.mcap", d / "engine.toml"
    _record(raw, ppm=-80.0, index_deg=40.0, rpm=2400.0, cycles=110, seed=3)
    _engine_file(engine, 48.0)
    summary = process_file(raw, out, engine=engine)
    return raw, out, summary


def test_a_drift_and_a_wrong_tdc_offset_are_stored_in_the_derived_file(drifting):
    raw, out, summary = drifting
    stored = read_info(out).stored_warnings
    assert stored == warning_lines(summary)  # the words process printed
    assert len(stored) == 2, stored
    offset, drift = stored
    found = re.search(r"stated tdc_offset_deg = \+48\.00 deg disagrees with the fired-cycle estimate ([+-][\d.]+) deg",
                      offset)
    assert found is not None, offset
    assert float(found.group(1)) == pytest.approx(40.0, abs=1.0)  # the simulator's index angle
    found = re.search(r"ran (\d+) ppm (fast|slow)", drift)
    assert found is not None and found.group(2) == "slow", drift
    assert float(found.group(1)) == pytest.approx(80.0, rel=0.15)
    assert "--adc-clock-ppm -" in drift
    # a plain list of strings in the section, for any MCAP reader
    section = [r for r in _records(out) if isinstance(r, Metadata) and r.name == "crankpress." + WARNINGS_SECTION]
    assert len(section) == 1 and json.loads(section[0].metadata["json"]) == stored


def test_info_shows_the_stored_warnings(drifting, capsys):
    raw, out, summary = drifting
    assert main(["info", str(out)]) == 0
    text = capsys.readouterr().out
    assert "warnings of its processing (2 warnings, as `crankpress process` printed them):" in text
    flat = " ".join(text.split())
    for w in warning_lines(summary):
        assert f"warning: {' '.join(w.split())}" in flat
    assert f"{WARNINGS_SECTION}: 2 lines (shown above)" in text
    assert main(["info", str(out), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["metadata"][WARNINGS_SECTION] == warning_lines(summary)


def test_a_clean_run_stores_none_and_its_data_is_unchanged(tmp_path, capsys):
    """No drift and the recording's own offset: ``[]`` stored, ``info`` shows no warnings; and a file with
    warnings differs from one without only by that metadata record (every chunk the same bytes)."""
    from crankpress.process.derived import write_derived
    from crankpress.process.offline import raw_runs, raw_topics
    from crankpress.process.pipeline import PipelineConfig, run

    raw, out = tmp_path / "raw.mcap", tmp_path / "out.mcap"
    _record(raw, ppm=0.0, index_deg=-25.0, rpm=1300.0, cycles=60, seed=8)
    summary = process_file(raw, out)
    assert summary.warnings == [] and read_info(out).stored_warnings == []
    assert WARNINGS_SECTION in open_recording(out).metadata  # stored, empty: not a file written before
    assert main(["info", str(out)]) == 0
    text = capsys.readouterr().out
    assert "warnings of its processing" not in text and "warning:" not in text
    assert f"{WARNINGS_SECTION}: none" in text
    # the section adds a metadata record after the data, nothing else
    info = read_info(raw)
    config = PipelineConfig.for_recording(info, calibration=None)
    files = {}
    for name, warnings in (("without", None), ("with", lambda: ["a warning"])):
        files[name] = tmp_path / f"{name}.mcap"
        write_derived(files[name], run(raw_runs(open_recording(raw), raw_topics(info), overlap=False), config),
                      config, source=raw, source_metadata=info.metadata, overlap=False, warnings=warnings)
    without, with_ = _records(files["without"]), _records(files["with"])
    assert [r.data for r in without if isinstance(r, Chunk)] == [r.data for r in with_ if isinstance(r, Chunk)]
    extra = [r for r in with_ if isinstance(r, Metadata) and r.name not in
             {m.name for m in without if isinstance(m, Metadata)}]
    assert [(r.name, r.metadata) for r in extra] == [("crankpress.warnings", {"json": '["a warning"]'})]
    assert WARNINGS_SECTION not in open_recording(files["without"]).metadata


def test_a_file_without_the_section_reads_as_none_and_a_bad_one_is_named():
    assert RecordingInfo.from_metadata({"provenance": {}}).stored_warnings == []
    with pytest.raises(ValueError, match=r"x\.mcap: metadata section 'warnings' is not a list of strings"):
        _ = RecordingInfo.from_metadata({WARNINGS_SECTION: "drifts"}, path="x.mcap").stored_warnings


def test_batch_counts_them_per_recording_also_when_up_to_date(drifting, tmp_path):
    raw, _, summary = drifting
    out = tmp_path / "out"
    job = BatchJob(raw, "drift", out, out / "derived" / "drift_processed.mcap", None,
                   engine=raw.with_name("engine.toml"), code=code_version())
    first = process_task(job)
    assert first.status == "processed" and first.stored_warnings == 2
    assert read_info(job.derived).stored_warnings == warning_lines(summary)
    again = process_task(job)
    assert again.status == "skipped" and again.stored_warnings == 2  # read from the derived file
    s = BatchSummary(processed=[], skipped=[raw], workers=1, scheduler="local:1",
                     stored_warnings=[(job.derived, again.stored_warnings, True)])
    text = format_batch_summary(s, out)
    assert "stored in its derived file (`crankpress info FILE` shows them)" in text
    assert f"{job.derived}: 2 warnings (up to date, not processed again)" in " ".join(text.split())


def test_the_mdf4_export_carries_them(drifting, tmp_path):
    from asammdf import MDF

    from crankpress.process.mdf_export import export_mdf4

    _, out, summary = drifting
    export_mdf4(out, tmp_path / "out.mf4")
    with MDF(tmp_path / "out.mf4") as mdf:
        header = json.loads(mdf.header.description)
        comment = mdf.header.comment
    assert header["metadata"][WARNINGS_SECTION] == warning_lines(summary)
    assert '<e name="warnings">' in comment  # common_properties, shown by CANape and the asammdf GUI
