"""Seeded fuzzing of every kind of file a user hands crankpress, through the real CLI.

Each input kind (TDMS and MDF4 files, CSV exports, CAN logs (BLF, ASC, candump, TRC), import mappings of
TDMS and CSV files, engine descriptions, simulator configurations, calibration tables, model files,
raw and processed recordings) is mutated and truncated at random (seeded: a failure is
reproducible from its case number), and the command that reads it is run in-process
with ``crankpress.cli.main``. A case passes when the command exits 0, exits 1 (it ran but
found nothing usable, and said so), or exits 2 with an error crankpress raised on purpose: an
exception class of crankpress, an ``OSError`` naming its file, or a ``ValueError`` raised by
crankpress's own code. Anything else
(``KeyError``, ``struct.error``, ``ZstdError``, a NumPy ``ValueError`` from deep inside
...) is a traceback a user would have seen and fails the test; so does a case that runs
longer than ``HANG_S`` seconds. A command that fails must leave no output file behind.

The quick run in ``make test`` mutates ``CRANKPRESS_FUZZ_N`` files per kind (default 12);
``make fuzz`` runs 1000 per kind. The recording fuzz of ``recover``/``info`` (nothing
lost, nothing faked) lives in tests/recording/test_recover_damage.py and takes the same setting.
"""

from __future__ import annotations

import json
import os
import re
import signal
import traceback
from pathlib import Path

import numpy as np
import pytest

import crankpress
import crankpress.acquire
import crankpress.cli as cli
import crankpress.model
import crankpress.process
import crankpress.viz
from crankpress.acquire.capture import record
from crankpress.acquire.sim.config import SimConfig
from crankpress.acquire.sim.testbed import SimTestBed

N_CASES = int(os.environ.get("CRANKPRESS_FUZZ_N", "12"))
HANG_S = 30


_SOURCE_ROOTS = tuple(Path(m.__file__).resolve().parent for m in (crankpress, crankpress.acquire, crankpress.process,
                                                                 crankpress.model, crankpress.viz))


class Hang(Exception):
    """A fuzz case ran longer than HANG_S."""


def _is_deliberate(exc: BaseException) -> bool:
    """Whether ``exc`` is an error crankpress raised on purpose (a named error, not a crash)."""
    if isinstance(exc, OSError) and exc.filename is not None:
        return True
    if type(exc).__module__.startswith("crankpress"):
        return True
    if type(exc) is ValueError:  # deliberate when raised by crankpress's own code
        tb = traceback.extract_tb(exc.__traceback__)
        return bool(tb) and any(Path(tb[-1].filename).resolve().is_relative_to(root) for root in _SOURCE_ROOTS)
    return False


def run_case(argv: list[str], outputs=(), monkeypatch=None) -> tuple[int, str]:
    """Run ``crankpress ARGV`` in-process; fail on a crash, a hang or a failed run's leftovers."""
    caught: list[BaseException] = []
    real = cli.error_line

    def spy(exc):
        caught.append(exc)
        return real(exc)

    def on_alarm(signum, frame):
        raise Hang(f"crankpress {' '.join(argv)} ran longer than {HANG_S} s")

    monkeypatch.setattr(cli, "error_line", spy)
    old = signal.signal(signal.SIGALRM, on_alarm)
    signal.alarm(HANG_S)
    try:
        status = cli.main(argv)
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)
        monkeypatch.setattr(cli, "error_line", real)
    for exc in caught:
        if isinstance(exc, Hang):
            raise exc
        if not _is_deliberate(exc):
            raise AssertionError(f"crankpress {' '.join(argv)}: a crash, not a named error: "
                                 f"{''.join(traceback.format_exception(exc))}")
    assert status in (0, 1, 2), (argv, status)
    if status != 0:
        for out in outputs:
            left = [p.name for p in Path(out).parent.glob(Path(out).name + "*")]
            assert not left, f"crankpress {' '.join(argv)} failed but left {left}"
    return status, repr(caught[-1]) if caught else ""


# ---- mutators ------------------------------------------------------------------------------

def mutate_bytes(data: bytes, rng: np.random.Generator) -> bytes:
    """One of: flip 1-8 bytes, truncate, zero a range, duplicate a range, insert junk."""
    b = bytearray(data)
    kind = int(rng.integers(0, 5))
    n = len(b)
    if kind == 0 or n < 4:
        for _ in range(int(rng.integers(1, 9))):
            if b:
                i = int(rng.integers(0, len(b)))
                b[i] ^= int(rng.integers(1, 256))
    elif kind == 1:
        b = b[:int(rng.integers(0, n))]
    elif kind == 2:
        i, length = int(rng.integers(0, n)), int(rng.integers(1, 64))
        b[i:i + length] = bytes(len(b[i:i + length]))
    elif kind == 3:
        i, j = sorted(int(x) for x in rng.integers(0, n, 2))
        b[j:j] = b[i:min(j, i + 256)]
    else:
        i = int(rng.integers(0, n))
        b[i:i] = rng.integers(0, 256, int(rng.integers(1, 32)), dtype=np.uint8).tobytes()
    return bytes(b)


JUNK = ["nan", "inf", "-inf", "-1", "0", "1e308", "-1e308", "3", "\"x\"", "[]", "[1, 2]", "{}", "true",
        "\"\"", "2147483648", "-0.0", "\"p_cyl9\"", "1.5"]


def mutate_toml(text: str, rng: np.random.Generator) -> str:
    """A TOML file with a value replaced by junk, a line dropped or duplicated, or bytes mutated."""
    lines = text.splitlines()
    kind = int(rng.integers(0, 5))
    if kind == 4 or not lines:
        return mutate_bytes(text.encode(), rng).decode("utf-8", "replace")
    i = int(rng.integers(0, len(lines)))
    if kind == 0 and "=" in lines[i]:
        key = lines[i].split("=", 1)[0]
        lines[i] = f"{key}= {JUNK[int(rng.integers(0, len(JUNK)))]}"
    elif kind == 1:
        del lines[i]
    elif kind == 2:
        lines.insert(i, lines[i])
    else:
        j = int(rng.integers(0, len(lines)))
        lines[i], lines[j] = lines[j], lines[i]
    return "\n".join(lines) + "\n"


CSV_JUNK = ["", "nan", "inf", "-inf", "1_000", "x", "1e308", "-1e308", "0x10", "1,5", "\"2\"", " ", "1e-400"]


def mutate_csv(text: str, rng: np.random.Generator) -> str:
    """A text export with a field replaced by junk, a row dropped, repeated or moved (time going
    back), the file cut mid-row, a field added or removed, or bytes mutated."""
    lines = text.splitlines(keepends=True)
    kind = int(rng.integers(0, 7))
    if kind == 6 or len(lines) < 3:
        return mutate_bytes(text.encode(), rng).decode("utf-8", "replace")
    i = int(rng.integers(0, len(lines)))
    if kind == 0:
        fields = lines[i].rstrip("\n").split(",")
        fields[int(rng.integers(0, len(fields)))] = CSV_JUNK[int(rng.integers(0, len(CSV_JUNK)))]
        lines[i] = ",".join(fields) + "\n"
    elif kind == 1:
        del lines[i]
    elif kind == 2:
        lines[i:i] = lines[i:i + int(rng.integers(1, 50))]
    elif kind == 3:
        j = int(rng.integers(1, len(lines)))
        lines[i], lines[j] = lines[j], lines[i]
    elif kind == 4:
        cut = int(rng.integers(0, len(text)))
        return text[:cut]
    else:
        fields = lines[i].rstrip("\n").split(",")
        if int(rng.integers(0, 2)) and len(fields) > 1:
            del fields[int(rng.integers(0, len(fields)))]
        else:
            fields.insert(int(rng.integers(0, len(fields) + 1)), "0.5")
        lines[i] = ",".join(fields) + "\n"
    return "".join(lines)


JSON_JUNK = [float("nan"), float("inf"), -1, 0, 1e308, "x", [], {}, True, None, [0.0] * 3, 7, -1e-9]


def mutate_json(text: str, rng: np.random.Generator) -> str:
    """A JSON document with one value (or list element) replaced by junk or a key removed."""
    if int(rng.integers(0, 4)) == 0:
        return mutate_bytes(text.encode(), rng).decode("utf-8", "replace")
    doc = json.loads(text)
    paths = []

    def walk(node, path):
        if isinstance(node, dict):
            for k, v in node.items():
                paths.append(path + (k,))
                walk(v, path + (k,))
        elif isinstance(node, list) and node:
            for i in sorted({0, len(node) // 2, len(node) - 1}):
                paths.append(path + (i,))
                walk(node[i], path + (i,))

    walk(doc, ())
    if not paths:
        return "[]"
    path = paths[int(rng.integers(0, len(paths)))]
    parent = doc
    for k in path[:-1]:
        parent = parent[k]
    if isinstance(parent, dict) and int(rng.integers(0, 3)) == 0:
        del parent[path[-1]]
    elif isinstance(parent[path[-1]], list) and int(rng.integers(0, 2)) == 0:
        parent[path[-1]] = parent[path[-1]][: int(rng.integers(0, len(parent[path[-1]]) + 1))]
    else:
        parent[path[-1]] = JSON_JUNK[int(rng.integers(0, len(JSON_JUNK)))]
    return json.dumps(doc)


# ---- the genuine inputs ---------------------------------------------------------------------

@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    """A raw recording, its processed file, a calibration table, a small model, a TDMS file
    with its mapping and CAN logs, all made by the real commands."""
    pytest.importorskip("nptdms")
    import can
    from helpers.can_logs import ecu
    from helpers.mdf import write_mf4
    from helpers.own_data_files import BENCH_FS, bench_signals, doc_files, write_bench_csv
    from helpers.tdms import _write_tdms

    from crankpress.recording.reader import open_recording

    d = tmp_path_factory.mktemp("fuzz_inputs")
    cfg = SimConfig().replace(adc={"sample_rate_hz": 20e3})
    raw = d / "raw.mcap"
    record(SimTestBed(cfg, cycles=44, seed=5), raw, progress=False)
    short = d / "short.mcap"
    record(SimTestBed(cfg, cycles=4, seed=6), short, progress=False)
    coast = d / "coast.mcap"
    record(SimTestBed(mode="coast_down", seed=1), coast, progress=False)
    enc = d / "enc.json"
    assert cli.main(["calibrate", str(coast), "-o", str(enc)]) == 0
    proc = d / "proc.mcap"
    assert cli.main(["process", str(raw), "--encoder", str(enc), "-o", str(proc)]) == 0
    model = d / "m"
    # on the lagged prior: the model files then hold every estimator kind, the prior nested in the main file
    assert cli.main(["train", str(proc), "-o", str(model), "--epochs", "3", "--hidden", "4", "--train-cycles", "10",
                     "--val-cycles", "5", "--prior", "lagged", "--quiet"]) == 0
    tdms = d / "bed.tdms"
    _write_tdms(tdms, open_recording(short))
    mf4 = write_mf4(d / "bed.mf4", open_recording(short))  # the same channels as MDF4
    tutorial = (Path(__file__).resolve().parents[2] / "docs" / "tutorial.md").read_text()
    mapping = d / "bed.toml"
    mapping.write_text(re.search(r"```toml\n(.*?)```", tutorial, re.S).group(1))
    frames = ecu(False).frames()[:3000]
    logs = {}
    for suffix, writer in ((".blf", can.BLFWriter), (".asc", can.ASCWriter), (".log", can.CanutilsLogWriter),
                           (".trc", can.TRCWriter)):
        logs[suffix] = d / f"vehicle{suffix}"
        w = writer(str(logs[suffix]))
        for m in frames:
            w.on_message_received(m)
        w.stop()
    engine = d / "engine.toml"
    assert cli.main(["engine-config", "-o", str(engine)]) == 0
    sim = d / "sim.toml"
    assert cli.main(["sim-config", "-o", str(sim)]) == 0
    bench, bench_map = d / "bench.csv", d / "bench_map.toml"
    t, enc_v, tdc_v, p_volts, _ = bench_signals(BENCH_FS, speed_rpm=1300, load_nm=30, cycles=3, seed=6, noise_seed=1)
    write_bench_csv(bench, t, enc_v, tdc_v, p_volts)
    bench_map.write_text(doc_files()["bench.toml"])
    return {"dir": d, "raw": raw, "short": short, "enc": enc, "proc": proc, "model": model.with_suffix(".json"),
            "tdms": tdms, "mf4": mf4, "map": mapping, "logs": logs, "engine": engine, "sim": sim, "bench": bench,
            "bench_map": bench_map}


def _cases(seed: int):
    rng = np.random.default_rng(seed)
    for i in range(N_CASES):
        yield i, rng


def _copy_model(src_json: Path, dst_dir: Path) -> Path:
    """The model bundle's files under ``dst_dir`` (same stem)."""
    stem = src_json.name[: -len(".json")]
    for p in src_json.parent.glob(stem + ".*"):
        (dst_dir / p.name).write_bytes(p.read_bytes())
    return dst_dir / src_json.name


# ---- the tests ---------------------------------------------------------------------------

@pytest.mark.slow
def test_fuzz_tdms_files(inputs, tmp_path, monkeypatch):
    data = inputs["tdms"].read_bytes()
    for i, rng in _cases(101):
        bad = tmp_path / f"t{i}.tdms"
        bad.write_bytes(mutate_bytes(data, rng))
        out = tmp_path / f"t{i}.mcap"
        run_case(["import", str(bad), "--map", str(inputs["map"]), "-o", str(out)], [out], monkeypatch)


@pytest.mark.slow
def test_fuzz_mdf_files(inputs, tmp_path, monkeypatch):
    data = inputs["mf4"].read_bytes()
    for i, rng in _cases(102):
        bad = tmp_path / f"f{i}.mf4"
        bad.write_bytes(mutate_bytes(data, rng))
        out = tmp_path / f"f{i}.mcap"
        run_case(["import", str(bad), "--map", str(inputs["map"]), "-o", str(out)], [out], monkeypatch)


@pytest.mark.parametrize("suffix", [".blf", ".asc", ".log", ".trc"])
def test_fuzz_can_logs(inputs, tmp_path, monkeypatch, suffix):
    data = inputs["logs"][suffix].read_bytes()
    for i, rng in _cases(202 + len(suffix)):
        bad = tmp_path / f"c{i}{suffix}"
        bad.write_bytes(mutate_bytes(data, rng))
        out = tmp_path / f"c{i}.mcap"
        run_case(["import", str(bad), "-o", str(out)], [out], monkeypatch)


def test_fuzz_mappings(inputs, tmp_path, monkeypatch):
    text = inputs["map"].read_text()
    for i, rng in _cases(303):
        bad = tmp_path / f"map{i}.toml"
        bad.write_text(mutate_toml(text, rng), encoding="utf-8")
        out = tmp_path / f"m{i}.mcap"
        run_case(["import", str(inputs["tdms"]), "--map", str(bad), "-o", str(out)], [out], monkeypatch)


def test_fuzz_calibration_tables(inputs, tmp_path, monkeypatch):
    text = inputs["enc"].read_text()
    statuses = []
    for i, rng in _cases(404):
        bad = tmp_path / f"enc{i}.json"
        bad.write_text(mutate_json(text, rng), encoding="utf-8")
        out = tmp_path / f"p{i}.mcap"
        statuses.append(run_case(["process", str(inputs["short"]), "--encoder", str(bad), "-o", str(out)], [out],
                                 monkeypatch)[0])
    assert 2 in statuses  # the mutations do reach the validation


@pytest.mark.slow
def test_fuzz_model_files(inputs, tmp_path, monkeypatch):
    src = inputs["model"]
    for i, rng in _cases(505):
        d = tmp_path / f"model{i}"
        d.mkdir()
        model = _copy_model(src, d)
        victims = sorted(d.iterdir())
        victim = victims[int(rng.integers(0, len(victims)))]
        if victim.suffix == ".json":
            victim.write_text(mutate_json(victim.read_text(), rng), encoding="utf-8")
        else:
            victim.write_bytes(mutate_bytes(victim.read_bytes(), rng))
        out = tmp_path / f"pred{i}.mcap"
        run_case(["predict", "--model", str(model), str(inputs["proc"]), "-o", str(out)], [out], monkeypatch)


@pytest.mark.parametrize("which", ["short", "proc"])
@pytest.mark.slow
def test_fuzz_recordings_through_process_and_evaluate(inputs, tmp_path, monkeypatch, which):
    """Mutated raw recordings through ``process``, mutated processed ones through ``evaluate``."""
    data = inputs[which].read_bytes()
    for i, rng in _cases(606 + len(which)):
        bad = tmp_path / f"r{i}.mcap"
        bad.write_bytes(mutate_bytes(data, rng))
        out = tmp_path / f"o{i}.mcap"
        if which == "short":
            run_case(["process", str(bad), "-o", str(out)], [out], monkeypatch)
        else:
            run_case(["evaluate", "--model", str(inputs["model"]), str(bad)], [], monkeypatch)


def test_fuzz_engine_descriptions(inputs, tmp_path, monkeypatch):
    """Mutated engine descriptions through ``process`` (the short raw recording)."""
    text = inputs["engine"].read_text()
    statuses = []
    for i, rng in _cases(707):
        bad = tmp_path / f"engine{i}.toml"
        bad.write_text(mutate_toml(text, rng), encoding="utf-8")
        out = tmp_path / f"e{i}.mcap"
        statuses.append(run_case(["process", str(inputs["short"]), "--encoder", str(inputs["enc"]), "--engine",
                                  str(bad), "-o", str(out)], [out], monkeypatch)[0])
    assert statuses.count(0) < len(statuses) or N_CASES < 5  # the mutations do reach the validation


@pytest.mark.slow
def test_fuzz_simulator_configs(inputs, tmp_path, monkeypatch):
    """Mutated simulator configurations through ``record`` (0.3 s of recorded time at most)."""
    text = inputs["sim"].read_text()
    for i, rng in _cases(808):
        bad = tmp_path / f"bed{i}.toml"
        bad.write_text(mutate_toml(text, rng), encoding="utf-8")
        out = tmp_path / f"s{i}.mcap"
        run_case(["record", "--config", str(bad), "--cycles", "2", "--duration", "0.3", "-q", "-o", str(out)],
                 [out], monkeypatch)


@pytest.mark.slow
def test_fuzz_text_exports(inputs, tmp_path, monkeypatch):
    """Mutated CSV exports (the bench's sampled encoder and pressure) through ``import``."""
    text = inputs["bench"].read_text()
    mapping = tmp_path / "bench_map.toml"
    mapping.write_text(inputs["bench_map"].read_text())
    for i, rng in _cases(909):
        bad = tmp_path / f"bench{i}.csv"
        bad.write_text(mutate_csv(text, rng), encoding="utf-8")
        out = tmp_path / f"b{i}.mcap"
        run_case(["import", str(bad), "--map", str(mapping), "-o", str(out)], [out], monkeypatch)


def test_fuzz_text_mappings(inputs, tmp_path, monkeypatch):
    """Mutated mappings of a CSV export (sampled encoder tracks, the engine tables) through ``import``."""
    text = inputs["bench_map"].read_text()
    for i, rng in _cases(1010):
        bad = tmp_path / f"bmap{i}.toml"
        bad.write_text(mutate_toml(text, rng), encoding="utf-8")
        out = tmp_path / f"bm{i}.mcap"
        run_case(["import", str(inputs["bench"]), "--map", str(bad), "-o", str(out)], [out], monkeypatch)
