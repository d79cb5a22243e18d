"""crankpress batch on Dask distributed: the campaign equals the sequential `crankpress process` outputs bit
for bit, a corrupt file fails alone, a killed batch resumes with only the rest, the same on a scheduler
with two workers started here; up to date / never replace a user's file, task by task."""

from __future__ import annotations

import dataclasses
import json
import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pyarrow as pa
import pytest
from helpers.processes import stop_group

from crankpress.acquire.capture import record
from crankpress.acquire.sim.teeth_source import SimTeethSource
from crankpress.acquire.sim.testbed import SimTestBed
from crankpress.cli import main
from crankpress.cli.batch import warm_worker
from crankpress.cli.model import model_files
from crankpress.cli.study import sim_config
from crankpress.process.batch import (
    MANIFEST_DIR,
    BatchError,
    BatchJob,
    code_version,
    files_sha256,
    inputs_root,
    process_task,
    run_batch,
)
from crankpress.process.cycle_table import cycle_table, read_campaign, recording_key
from crankpress.process.derived import sha256_of

pytestmark = pytest.mark.slow

#: The good recordings of the campaign (relative to its runs/ folder): two speeds of the default engine,
#: the study's engine "c" (3 cylinders, another encoder), a 60-2 tooth wheel with pressure, and a CAN
#: tooth stream without pressure (kinematics only: no rows in the table).
GOOD = ("default/fired_1000.mcap", "default/fired_2000.mcap", "c/fired.mcap", "teeth/wheel.mcap", "teeth/can.mcap")
TRUNCATED = "default/truncated.mcap"


@pytest.fixture(scope="module")
def campaign(tmp_path_factory):
    """Six raw recordings of about a second (one truncated) and each good one processed by `crankpress
    process`, sequentially, into seq/ (as the reference)."""
    d = tmp_path_factory.mktemp("campaign")
    runs = d / "runs"
    for sub in ("default", "c", "teeth"):
        (runs / sub).mkdir(parents=True)
    record(SimTestBed(speed_rpm=1000, load_nm=10, cycles=10, seed=1), runs / GOOD[0], progress=False)
    record(SimTestBed(speed_rpm=2000, load_nm=20, cycles=16, seed=2), runs / GOOD[1], progress=False)
    record(SimTestBed(sim_config("c"), speed_rpm=1500, load_nm=15, cycles=12, seed=3), runs / GOOD[2], progress=False)
    record(SimTeethSource(SimTestBed(speed_rpm=1200, load_nm=10, cycles=10, seed=4)), runs / GOOD[3], progress=False)
    record(SimTeethSource(SimTestBed(speed_rpm=1200, load_nm=10, cycles=10, seed=5), can=True), runs / GOOD[4],
           progress=False)
    data = (runs / GOOD[0]).read_bytes()
    (runs / TRUNCATED).write_bytes(data[: len(data) * 2 // 5])  # cut off mid-file: no summary, a chunk torn
    seq = d / "seq"
    seq.mkdir()
    for rel in GOOD:
        assert main(["process", str(runs / rel), "-o", str(seq / f"{recording_key(runs / rel, runs)}.mcap"),
                     "-q"]) == 0
    return SimpleNamespace(d=d, runs=runs, seq=seq, good=[runs / r for r in GOOD], truncated=runs / TRUNCATED)


def reference_table(c, names=GOOD) -> pa.Table:
    """The campaign table of the sequential outputs (those with cycles), by cycle_table."""
    tables = []
    for rel in names:
        src = c.runs / rel
        key = recording_key(src, c.runs)
        derived = c.seq / f"{key}.mcap"
        try:
            tables.append(cycle_table(derived, recording=key, source_sha256=sha256_of(src)))
        except ValueError:  # no cycles (no pressure)
            continue
    return pa.concat_tables(tables)


def assert_bitwise_equal(got: pa.Table, want: pa.Table) -> None:
    """Equal rows, bit for bit (NaN payloads too), whatever the row order and the column order."""
    keys = [("recording", "ascending"), ("cycle", "ascending"), ("cylinder", "ascending")]
    got, want = got.sort_by(keys), want.sort_by(keys)
    assert sorted(got.column_names) == sorted(want.column_names)
    assert got.num_rows == want.num_rows > 0
    for name in want.column_names:
        a, b = got.column(name).to_numpy(zero_copy_only=False), want.column(name).to_numpy(zero_copy_only=False)
        if a.dtype.kind == "f":
            assert np.array_equal(a.view(np.int64), b.view(np.int64)), name
        else:
            assert list(a) == list(b), name


def test_local_cluster_equals_sequential_process_and_isolates_a_corrupt_file(campaign):
    out = campaign.d / "out_local"
    s = run_batch([*campaign.good, campaign.truncated], out, scheduler="local:2", progress=False, warm=warm_worker)
    assert s.workers == 2
    assert [p.name for p in s.processed] == [p.name for p in campaign.good]
    assert s.skipped == []
    assert [p for p, _ in s.failed] == [campaign.truncated.resolve()]
    assert "IncompleteRecordingError" in s.failed[0][1] and "crankpress recover" in s.failed[0][1]
    assert set(s.task_s) == set(s.processed) and all(t > 0 for t in s.task_s.values())
    failures = pa.parquet.read_table(out / "failures.parquet").to_pydict()
    assert failures["path"] == [str(campaign.truncated.resolve())] and failures["reason"] == [s.failed[0][1]]
    assert_bitwise_equal(read_campaign(out), reference_table(campaign))
    for src in campaign.good:  # the derived recordings: the same bytes as `crankpress process` wrote
        rel = src.relative_to(campaign.runs)
        derived = out / "derived" / rel.with_name(f"{src.stem}_processed.mcap")
        assert derived.read_bytes() == (campaign.seq / f"{recording_key(src, campaign.runs)}.mcap").read_bytes()
    assert not (out / "cycles" / "recording=teeth__can").exists()  # no pressure: processed, no rows
    assert sorted(p.name for p in (out / MANIFEST_DIR).glob("*.json")) == sorted(
        f"{recording_key(p, campaign.runs)}.json" for p in campaign.good)


def _summary_counts(text: str) -> tuple[int, int, int]:
    m = re.search(r"processed (\d+), skipped (\d+) \(up to date\), failed (\d+)", text)
    assert m is not None, text
    return int(m[1]), int(m[2]), int(m[3])


def test_killed_batch_resumes_with_only_the_rest(campaign, capsys):
    out = campaign.d / "out_killed"
    argv = [sys.executable, "-m", "crankpress", "batch", *map(str, campaign.good), "--out", str(out),
            "--scheduler", "local:1", "-q"]
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True)
    manifests = out / MANIFEST_DIR
    try:
        deadline = time.monotonic() + 240
        while len(list(manifests.glob("*.json"))) < 2:  # 2 of 5 done: the kill lands with 3 still to do
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "2 recordings not done in 240 s"
            time.sleep(0.05)
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=60)
        assert proc.returncode == 130 and "interrupted" in err.decode()
    finally:
        stop_group(proc)
    done = sorted(p.stem for p in manifests.glob("*.json"))
    assert 2 <= len(done) < len(campaign.good)
    status = main(["batch", *map(str, campaign.good), "--out", str(out), "--scheduler", "local:2", "-q"])
    assert status == 0
    assert _summary_counts(capsys.readouterr().out) == (len(campaign.good) - len(done), len(done), 0)
    assert_bitwise_equal(read_campaign(out), reference_table(campaign))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_scheduler_with_two_workers_started_here(campaign):
    port = _free_port()
    dask = str(Path(sys.executable).with_name("dask"))
    quiet = ["--dashboard-address", "127.0.0.1:0", "--no-dashboard"]
    started = [subprocess.Popen([dask, "scheduler", "--host", "127.0.0.1", "--port", str(port), *quiet],
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)]
    try:
        for _ in range(2):
            started.append(subprocess.Popen([dask, "worker", f"tcp://127.0.0.1:{port}", "--nthreads", "1", "--host",
                                             "127.0.0.1", *quiet], stdout=subprocess.DEVNULL,
                                            stderr=subprocess.DEVNULL, start_new_session=True))
        out = campaign.d / "out_tcp"
        inputs = [*campaign.good[:4], campaign.truncated]
        s = run_batch(inputs, out, scheduler=f"tcp://127.0.0.1:{port}", progress=False, warm=warm_worker)
    finally:
        for proc in reversed(started):
            stop_group(proc)
    assert s.workers == 2 and len(s.processed) == 4 and [p for p, _ in s.failed] == [campaign.truncated.resolve()]
    assert_bitwise_equal(read_campaign(out), reference_table(campaign, GOOD[:4]))


def _job(c, out: Path, src: Path, **kw) -> BatchJob:
    root = inputs_root(c.good)
    rel = src.resolve().relative_to(root)
    return BatchJob(src.resolve(), recording_key(src.resolve(), root), out,
                    out / "derived" / rel.with_name(f"{src.stem}_processed.mcap"), None,
                    inputs_sha256=(("encoder_sha256", None), ("engine_sha256", None)), code=code_version(), **kw)


def test_a_task_is_skipped_only_when_up_to_date_and_never_replaces_a_users_file(campaign, tmp_path):
    out = tmp_path / "out"
    job = _job(campaign, out, campaign.good[0])
    assert process_task(job).status == "processed"
    assert process_task(job).status == "skipped"
    assert process_task(dataclasses.replace(job, force=True)).status == "processed"
    engine = tmp_path / "engine.toml"
    assert main(["engine-config", "-o", str(engine)]) == 0
    other = dataclasses.replace(job, inputs_sha256=(("encoder_sha256", None),
                                                    ("engine_sha256", files_sha256([engine]))))
    assert process_task(other).status == "processed"  # another engine description: redone
    assert process_task(dataclasses.replace(job, code=job.code + "x")).status == "processed"  # other code
    part = next((out / "cycles").glob("recording=*/part-0.parquet"))
    part.unlink()  # an output gone: redone
    assert process_task(job).status == "processed" and part.exists()
    (out / MANIFEST_DIR / f"{job.key}.json").unlink()  # killed after its derived file, before the manifest:
    assert process_task(job).status == "processed"  # the file is this source's derived recording, replaced
    mine = _job(campaign, out, campaign.good[1])
    mine.derived.parent.mkdir(parents=True, exist_ok=True)
    mine.derived.write_text("my notes\n")
    with pytest.raises(BatchError, match="is not an output of crankpress batch"):
        process_task(mine)
    assert mine.derived.read_text() == "my notes\n"
    assert not (out / MANIFEST_DIR / f"{mine.key}.json").exists()


def _exit_worker(model, derived, predicted, **kw):
    """A prediction step that ends its worker process at once (as the kernel's OOM killer would)."""
    os._exit(1)


def test_a_worker_that_dies_fails_its_recording_only(campaign, tmp_path):
    """The recording with cycles reaches the prediction step, whose worker dies there: it fails, with the
    reason in words; the one without pressure (nothing to predict) is processed on the restarted worker."""
    out = tmp_path / "out"
    can, fired = campaign.good[4], campaign.good[1]
    s = run_batch([fired, can], out, scheduler="local:1", progress=False, model=fired, predict=_exit_worker)
    assert s.processed == [can.resolve()]
    assert [p for p, _ in s.failed] == [fired.resolve()] and "worker processing it died" in s.failed[0][1]


def test_model_predicts_every_recording_with_cycles(campaign, capsys):
    d = campaign.d / "model"
    d.mkdir()
    assert main(["train", str(campaign.seq / "default__fired_2000.mcap"), "-o", str(d / "m"), "--epochs", "2",
                 "--train-cycles", "6", "--val-cycles", "4", "--gap", "0", "-q"]) == 0
    fired, can = campaign.good[0], campaign.good[4]
    out = campaign.d / "out_model"
    assert main(["batch", str(fired), str(can), "--out", str(out), "--model", str(d / "m.json"),
                 "--scheduler", "local:1", "-q"]) == 0
    assert _summary_counts(capsys.readouterr().out) == (2, 0, 0)
    seq = campaign.seq / f"{recording_key(fired, campaign.runs)}.mcap"
    assert main(["predict", "--model", str(d / "m.json"), str(seq), "-o", str(d / "pred.mcap"), "-q"]) == 0
    key = recording_key(fired, campaign.runs)
    want = cycle_table(seq, recording=key, source_sha256=sha256_of(fired), predicted=d / "pred.mcap")
    got = read_campaign(out)
    assert "reconstructed_pmax_bar" in got.column_names
    assert_bitwise_equal(got.select(want.column_names), want)
    assert (out / "derived" / "default" / "fired_1000_pred.mcap").is_file()
    assert not (out / "derived" / "teeth" / "can_pred.mcap").exists()  # no cycles: nothing to predict
    made_from = json.loads((out / MANIFEST_DIR / f"{key}.json").read_text())["made_from"]
    weights = model_files(d / "m.json")
    assert weights and made_from["model_sha256"] == files_sha256([d / "m.json", *weights])  # weights count too


def test_a_tasks_notes_keep_the_flag_and_prediction_warnings(tmp_path):
    """A clipped recording (SATURATED cycles, which `process` warns of) and a prediction that warns: the
    task's notes, which the batch summary counts per warning, hold both (the clipping was not among them,
    and the prediction's warnings, handed on without the "warning:" prefix, were filtered out)."""
    from dataclasses import replace

    from crankpress.acquire.sim.config import SimConfig
    from crankpress.recording.reader import open_recording
    from crankpress.recording.recorder import Recorder

    src = tmp_path / "runs" / "clip.mcap"
    src.parent.mkdir()
    clipped = SimConfig().replace(pressure_sensor={"clip_v": 1.2})  # 18 bar: Pmax ~ 18-20 bar at 20 N m
    record(SimTestBed(clipped, speed_rpm=1000, load_nm=20, cycles=8, seed=0), src, progress=False)

    def predict(model, derived, predicted, *, overwrite, warn):
        with Recorder(predicted, {"prediction": {"model": str(model)}}) as rec:
            for _, _, b in open_recording(derived).iter_messages(["/derived/cycles"]):
                rec.write(replace(b, source="RAGD"), "/model/cycles")
        warn("its load 20 Nm lies outside the trained load range 10-10 Nm")

    out = tmp_path / "out"
    job = BatchJob(src, "clip", out, out / "derived" / "clip_processed.mcap", out / "derived" / "clip_pred.mcap",
                   model=src, predict=predict, code=code_version())
    result = process_task(job)
    assert result.status == "processed" and result.rows > 0
    flags = read_campaign(out).column("flags").to_pylist()
    assert any(f & 8 for f in flags)  # SATURATED cycles in the table ...
    assert any(n.startswith("warning: cylinder-cycles flagged SATURATED: raw samples at the ADC rail")
               for n in result.notes)  # ... and in the summary, once a recording whatever the counts
    assert "warning: its load 20 Nm lies outside the trained load range 10-10 Nm" in result.notes


def test_a_tasks_partition_keeps_every_reconstructed_row(tmp_path):
    """`batch --model`: a reconstructed cylinder cycle without a measured row (as `predict` gives cycle 1 of
    cylinder 1 of a simulated recording) is a row of the partition, its measured figures NaN; none dropped;
    the cycle of an outside_validity marker is marked in the outside_validity column."""
    from dataclasses import replace

    import pandas as pd

    from crankpress.recording.blocks import Marker
    from crankpress.recording.reader import open_recording
    from crankpress.recording.recorder import Recorder

    src = tmp_path / "runs" / "run.mcap"
    src.parent.mkdir()
    record(SimTestBed(speed_rpm=1000, load_nm=10, cycles=6, seed=2), src, progress=False)

    def predict(model, derived, predicted, *, overwrite, warn):
        rows = [b for _, _, b in open_recording(derived).iter_messages(["/derived/cycles"])]
        with Recorder(predicted, {"prediction": {"model": str(model)}}) as rec:
            for b in rows:
                rec.write(replace(b, source="RAGD"), "/model/cycles")
            rec.write(replace(rows[0], cycle=rows[-1].cycle + 1, pmax_bar=42.0, source="RAGD"), "/model/cycles")
            rec.write(Marker(0.0, "outside_validity", "its load 10 Nm lies outside the trained load range 20-20 Nm",
                             "/model/cycles", {"cycle": str(rows[0].cycle), "speed_rpm": "1000.0"}), "/events")

    out = tmp_path / "out"
    job = BatchJob(src, "run", out, out / "derived" / "run_processed.mcap", out / "derived" / "run_pred.mcap",
                   model=src, predict=predict, code=code_version())
    result = process_task(job)
    measured = [b for _, _, b in open_recording(job.derived).iter_messages(["/derived/cycles"])]
    assert result.rows == len(measured) + 1
    t = read_campaign(out).to_pandas().sort_values(["cycle", "cylinder"])
    assert len(t) == len(measured) + 1
    last = t.iloc[-1]
    assert (last["cycle"], last["reconstructed_pmax_bar"]) == (measured[-1].cycle + 1, 42.0)
    assert np.isnan(last["pmax_bar"]) and pd.isna(last["source"]) and last["reconstructed_source"] == "RAGD"
    first = measured[0].cycle  # its outside_validity marker: every cylinder of that cycle, no other
    assert t["outside_validity"].tolist() == [c == first for c in t["cycle"]]


def test_a_campaigns_adc_clock_is_applied_and_part_of_up_to_date(tmp_path):
    """``batch --adc-clock-ppm`` (a campaign recorded with one pair of DAQ devices whose clocks differ)
    processes every recording as ``process --adc-clock-ppm`` does, and another clock redoes it."""
    from crankpress.acquire.sim.config import SimConfig
    from crankpress.process.offline import process_file
    from crankpress.recording.reader import open_recording

    src = tmp_path / "runs" / "drift.mcap"
    src.parent.mkdir()
    record(SimTestBed(SimConfig().replace(adc={"clock_error_ppm": 60.0}), speed_rpm=1500, load_nm=15, cycles=60,
                      seed=1), src, progress=False)
    out = tmp_path / "out"
    job = BatchJob(src, "drift", out, out / "derived" / "drift_processed.mcap", None, code=code_version())
    plain = process_task(job)
    assert any("drifts against the crank" in n for n in plain.notes)
    fixed = dataclasses.replace(job, adc_clock_ppm=60.0)
    result = process_task(fixed)
    assert result.status == "processed"  # another clock: not up to date
    assert not any("drifts against the crank" in n for n in result.notes)
    alone = tmp_path / "alone.mcap"
    process_file(src, alone, adc_clock_ppm=60.0)
    got = [b.theta_pmax_deg for _, _, b in open_recording(job.derived).iter_messages(["/derived/cycles"])]
    assert got == [b.theta_pmax_deg for _, _, b in open_recording(alone).iter_messages(["/derived/cycles"])]
    assert process_task(fixed).status == "skipped"
