"""What a batch does with the files a campaign folder holds beside its raw recordings, task by task (no
cluster): an output of crankpress processed in place is left out with its reason (not a failure), an empty
file fails saying it is empty, and the summary's counts add up to the inputs."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from crankpress.acquire.capture import record
from crankpress.acquire.sim.config import SimConfig
from crankpress.acquire.sim.testbed import SimTestBed
from crankpress.cli import main
from crankpress.process.batch import BatchJob, BatchSummary, format_batch_summary, process_task
from crankpress.process.offline import process_file
from crankpress.recording.reader import RecordingError

#: Not the simulator's default engine: six cylinders (firing order 1-5-3-6-2-4), the index 7.5 deg after
#: firing TDC, no manifold channel.
SIX = SimConfig().replace(engine={"n_cylinders": 6, "firing_tdc_deg": (0.0, 480.0, 240.0, 600.0, 120.0, 360.0)},
                          encoder={"index_angle_deg": 7.5},
                          adc={"channels": ("p_cyl1", "p_cyl2", "p_cyl3", "p_cyl4", "p_cyl5", "p_cyl6")})


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    d = tmp_path_factory.mktemp("campaign") / "Prüfstand 2" / "day 1"
    d.mkdir(parents=True)
    record(SimTestBed(config=SIX, speed_rpm=2300, load_nm=25, cycles=8, seed=6), d / "six 2300.mcap", progress=False)
    process_file(d / "six 2300.mcap", d / "six 2300_processed.mcap", say=lambda _: None, warn=lambda _: None)
    (d / "empty.mcap").write_bytes(b"")
    return d


def _job(src: Path, out: Path) -> BatchJob:
    return BatchJob(src.resolve(), src.stem, out.resolve(), out.resolve() / "derived" / f"{src.stem}_x.mcap", None)


def test_an_output_processed_in_place_is_left_out_with_its_source_named(folder, tmp_path):
    """Before: ``ValueError: no raw encoder topics (/raw/encoder/...) nor tooth topics (/raw/teeth/...); give
    a raw recording``, counted as a failure (exit status 1 on every run of the same command)."""
    res = process_task(_job(folder / "six 2300_processed.mcap", tmp_path / "out"))
    assert res.status == "left_out"
    assert res.notes == ["it is a `crankpress process` output (made from six 2300.mcap), not a raw recording"]
    assert not (tmp_path / "out").exists()  # nothing written for it


def test_an_empty_file_fails_saying_it_is_empty(folder, tmp_path):
    """Before: "not an MCAP file (it does not start with the MCAP magic bytes)", as for a text file."""
    with pytest.raises(RecordingError, match=r"empty\.mcap: is empty \(0 bytes\); give a \.mcap recording"):
        process_task(_job(folder / "empty.mcap", tmp_path / "out"))


def test_the_summary_counts_every_input_once(folder, tmp_path):
    raw, done, empty = folder / "six 2300.mcap", folder / "six 2300_processed.mcap", folder / "empty.mcap"
    s = BatchSummary(processed=[raw], left_out=[(done, "it is a `crankpress process` output, not a raw recording")],
                     failed=[(empty, "RecordingError: is empty (0 bytes)")], wall_s=2.0, workers=1, scheduler="local:1",
                     task_s={raw: 1.0})
    text = format_batch_summary(s, tmp_path)
    assert text.splitlines()[0].startswith("batch of 3 recordings")
    assert ("processed 1, skipped 0 (up to date), left out 1 (crankpress outputs, not raw recordings), failed 1"
            in text)
    assert f"{done}:" in text and " ".join(text.split()).count("it is a `crankpress process` output") == 1
    assert s.ok is False  # the empty file failed; the processed one alone would not fail the batch


@pytest.mark.slow
def test_a_mixed_folder_on_a_cluster(folder, tmp_path):
    """A raw six-cylinder recording, a copy of it under another name, its output processed in place and an
    empty file, on a LocalCluster: the raw ones processed (the same bytes as `process` of each alone), the
    output left out, the empty file failed, every input counted once, and the copy named as the same file
    (before: nothing said the table held the same cycles twice)."""
    import pyarrow.compute as pc

    from crankpress.cli.batch import warm_worker
    from crankpress.process.batch import run_batch
    from crankpress.process.cycle_table import read_campaign

    raw = folder / "six 2300.mcap"
    copy = folder.parent / "day 2 é" / "six 2300 again.mcap"
    copy.parent.mkdir(exist_ok=True)
    copy.write_bytes(raw.read_bytes())
    inputs = [raw, copy, folder / "six 2300_processed.mcap", folder / "empty.mcap"]
    out = tmp_path / "results ø"
    s = run_batch(inputs, out, scheduler="local:1", progress=False, warm=warm_worker)
    assert (s.processed, s.skipped) == ([raw.resolve(), copy.resolve()], [])
    assert [p for p, _ in s.left_out] == [inputs[2].resolve()] and [p for p, _ in s.failed] == [inputs[3].resolve()]
    assert "is empty (0 bytes)" in s.failed[0][1]
    assert s.same_file == [(raw.resolve(), copy.resolve())]
    text = format_batch_summary(s, out)
    assert "processed 2, skipped 0 (up to date), left out 1 (crankpress outputs, not raw recordings), failed 1" in text
    assert "the same file (one SHA-256) under 2 names, so the table holds its cycles 2 times" in text
    for src, derived in ((raw, out / "derived" / "day 1" / "six 2300_processed.mcap"),
                         (copy, out / "derived" / "day 2 é" / "six 2300 again_processed.mcap")):
        alone = tmp_path / f"alone {src.stem}.mcap"
        assert main(["process", str(src), "-q", "-o", str(alone)]) == 0
        assert derived.read_bytes() == alone.read_bytes()
    table = read_campaign(out)
    assert sorted(set(table.column("recording").to_pylist())) == ["day 1__six 2300", "day 2 é__six 2300 again"]
    assert len(set(table.column("source_sha256").to_pylist())) == 1
    per_name = table.num_rows // 2
    assert pc.sum(pc.equal(table.column("recording"), "day 1__six 2300")).as_py() == per_name
    assert set(table.column("cylinder").to_pylist()) == {1, 2, 3, 4, 5, 6}


@pytest.mark.slow
def test_a_later_batch_of_part_of_the_campaign_keeps_its_keys(folder, tmp_path):
    """Before: `batch "runs/**/*.mcap"` then `batch "runs/a/*.mcap"` into the same --out processed runs/a's
    recordings again under shorter keys (``six`` beside ``a__six``, the common folder of the inputs being
    another), so the campaign table held their cycles twice. Now the campaign's folder is kept in --out
    and the second batch finds them up to date; an input outside it is refused before the cluster starts."""
    from crankpress.cli.batch import warm_worker
    from crankpress.process.batch import BatchError, run_batch
    from crankpress.process.cycle_table import read_campaign

    six = tmp_path / "runs" / "a" / "six.mcap"
    six.parent.mkdir(parents=True)
    six.write_bytes((folder / "six 2300.mcap").read_bytes())
    one = tmp_path / "runs" / "b é" / "one.mcap"
    one.parent.mkdir()
    one_cylinder = SimConfig().replace(engine={"n_cylinders": 1, "firing_tdc_deg": (0.0,)},
                                       adc={"channels": ("p_cyl1", "p_man")})
    record(SimTestBed(config=one_cylinder, speed_rpm=1300, load_nm=7, cycles=8, seed=11), one, progress=False)
    out = tmp_path / "results"
    first = run_batch([six, one], out, scheduler="local:1", progress=False, warm=warm_worker)
    assert first.processed == [six.resolve(), one.resolve()] and first.ok
    rows = read_campaign(out).num_rows
    second = run_batch([six], out, scheduler="local:1", progress=False, warm=warm_worker)
    assert (second.processed, second.skipped) == ([], [six.resolve()])
    table = read_campaign(out)
    assert sorted(set(table.column("recording").to_pylist())) == ["a__six", "b é__one"]
    assert table.num_rows == rows
    assert sorted(p.name for p in (out / "derived").iterdir()) == ["a", "b é"]
    stray = tmp_path / "elsewhere" / "x.mcap"
    stray.parent.mkdir()
    stray.write_bytes(six.read_bytes())
    says = (f"holds the campaign of the recordings under {re.escape(str(tmp_path / 'runs'))} .*"
            f"{re.escape(str(stray))} lies outside it: give these recordings another --out")
    with pytest.raises(BatchError, match=says):
        run_batch([stray], out, scheduler="local:1", progress=False, warm=warm_worker)
    from crankpress.process.batch import CAMPAIGN_FILE

    assert (out / CAMPAIGN_FILE).is_file() and not (out / "derived" / "x_processed.mcap").exists()
