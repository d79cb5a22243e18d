"""Every registered source against one contract, and sources added through entry points.

Each source in the registry needs a *case* here: a tiny working input and a few bad ones.
The same checks then run on all of them: the declaration (name, suffixes, one-line
description, options that ``from_options`` takes with the same defaults, the metadata
sections docs/importing.md lists), the blocks (typed blocks of crankpress.recording.blocks
only, time never decreasing on a topic, recordable), the metadata (JSON, exactly the
declared sections) and the errors (a missing, wrong or empty input is a SourceError that
names it). A source registered without a case fails here.
"""

import inspect
import json
import re
import sys
import types
from dataclasses import dataclass, field
from pathlib import Path
from unittest import mock

import can
import numpy as np
import pytest
from helpers.can_logs import ecu, teeth_of
from helpers.daq import TOML as DAQ_TOML

from crankpress.acquire.capture import record
from crankpress.acquire.sources import (
    SOURCES,
    SourceError,
    SourceWarning,
    available_sources,
    check_source_class,
    refresh_sources,
    source_class,
    source_for_file,
)
from crankpress.cli import main
from crankpress.recording.blocks import BLOCK_TYPES, AnalogBlock, CounterBlock, ToothBlock, TruthCycle
from crankpress.recording.codec import topic_for
from crankpress.recording.reader import open_recording

ROOT = Path(__file__).resolve().parents[2]
DOC = ROOT / "docs" / "importing.md"
REGISTERED = list(available_sources())

GARBAGE = bytes(range(256)) * 4  # not text, not any of the binary formats


@dataclass
class Case:
    """A working source of a tiny input, bad inputs, and one figure the blocks must show.

    ``bad`` holds ``(needle, call)``: ``call()`` must raise a SourceError whose message
    contains ``needle`` (the file, or for the live CAN source the interface).
    """

    make: object
    bad: list = field(default_factory=list)
    check: object = None


CASES = {}


def case(name):
    def register(func):
        CASES[name] = func
        return func
    return register


def drain(cls, *path, **options):
    """Build a source with ``from_options`` and read all its blocks (errors may come from either)."""
    with cls.from_options(*path, **options) as src:
        return list(src.blocks())


def bad_files(tmp_path, cls, suffix, **options):
    """A missing, a garbage and an empty file of ``suffix``, each read through ``cls``."""
    out = []
    for kind, data in (("missing", None), ("garbage", GARBAGE), ("empty", b"")):
        path = tmp_path / f"{kind}{suffix}"
        if data is not None:
            path.write_bytes(data)
        out.append((str(path), lambda p=path: drain(cls, p, **options)))
    return out


@case("sim")
def sim_case(tmp_path, monkeypatch):
    cls = source_class("sim")
    bad = []
    for name, data in (("missing.toml", None), ("garbage.toml", GARBAGE), ("empty.toml", b"# nothing set\n"),
                       ("typo.toml", b"[combustion]\nsoc_mean_degs = -18\n")):
        path = tmp_path / name
        if data is not None:
            path.write_bytes(data)
        bad.append((str(path), lambda p=path: drain(cls, config=p, cycles=2)))

    def check(blocks):  # 3 cycles = 6 revolutions: 2160 marks, 7 index edges (incl. the trigger)
        edges = {ch: sum(len(b) for b in blocks if isinstance(b, CounterBlock) and b.channel == ch)
                 for ch in ("rev", "deg")}
        assert edges == {"rev": 7, "deg": 3 * 720}
        assert {b.cycle for b in blocks if isinstance(b, TruthCycle)} == {0, 1, 2}

    return Case(lambda: cls.from_options(cycles=3, seed=1, sample_rate=20e3), bad, check)


@case("sim-teeth")
def sim_teeth_case(tmp_path, monkeypatch):
    cls = source_class("sim-teeth")
    missing = tmp_path / "missing.toml"
    bad = [(str(missing), lambda: drain(cls, config=missing, cycles=2)),
           ("--crank-wheel", lambda: drain(cls, crank_wheel="36-2-2", cycles=2))]

    def check(blocks):  # 3 cycles = 6 revolutions of a 36-2-1 wheel (33 teeth), no encoder
        tbs = [b for b in blocks if isinstance(b, ToothBlock)]
        assert {b.pattern for b in tbs} == {"36-2-1"} and 6 * 33 - 33 <= sum(len(b) for b in tbs) <= 6 * 33 + 33
        assert not [b for b in blocks if isinstance(b, CounterBlock)]

    return Case(lambda: cls.from_options(cycles=3, seed=1, sample_rate=20e3, crank_wheel="36-2-1"), bad, check)


@case("can")
def can_case(tmp_path, monkeypatch):
    cls = source_class("can")
    e = ecu(False)

    def make():
        src = cls.from_options(interface="virtual", channel="contract", idle_timeout=0.3)
        tx = can.Bus(interface="virtual", channel="contract", preserve_timestamps=True)
        try:
            for m in e.frames():
                tx.send(m)
        finally:
            tx.shutdown()
        return src

    bad = [("'no-such-interface'", lambda: drain(cls, interface="no-such-interface", channel="x")),
           ("--interface", lambda: drain(cls, channel="can0"))]

    def check(blocks):  # every tooth the simulated ECU sent
        assert teeth_of(blocks)[0].size == e.t_s.size

    return Case(make, bad, check)


@case("can-log")
def can_log_case(tmp_path, monkeypatch):
    cls = source_class("can-log")
    e = ecu(False)
    path = tmp_path / "run.blf"
    writer = can.BLFWriter(str(path))
    for m in e.frames():
        writer.on_message_received(m)
    writer.stop()
    bad = bad_files(tmp_path, cls, ".blf") + bad_files(tmp_path, cls, ".asc")

    def check(blocks):
        assert teeth_of(blocks)[0].size == e.t_s.size

    return Case(lambda: cls.from_options(path), bad, check)


@case("tdms")
def tdms_case(tmp_path, monkeypatch):
    pytest.importorskip("nptdms")
    from helpers.tdms import MAP, _write_tdms

    from crankpress.acquire.sim.testbed import SimTestBed

    cls = source_class("tdms")
    sim = tmp_path / "sim.mcap"
    record(SimTestBed.from_options(cycles=2, seed=2, sample_rate=20e3), sim, progress=False)
    orig = open_recording(sim)
    path = _write_tdms(tmp_path / "run.tdms", orig)
    mapping = tmp_path / "map.toml"
    mapping.write_text(MAP)
    bad = bad_files(tmp_path, cls, ".tdms", mapping=mapping)
    bad.append((str(path), lambda: drain(cls, path)))  # no --map

    def check(blocks):  # the 360 ppr edges of the simulated run, all of them
        n = sum(len(b) for b in blocks if isinstance(b, CounterBlock) and b.channel == "deg")
        assert n == sum(len(b) for b in orig.blocks("/raw/encoder/deg"))

    return Case(lambda: cls.from_options(path, mapping=mapping), bad, check)


@case("mdf")
def mdf_case(tmp_path, monkeypatch):
    pytest.importorskip("asammdf")
    from helpers.mdf import write_mf4
    from helpers.tdms import MAP

    from crankpress.acquire.sim.testbed import SimTestBed

    cls = source_class("mdf")
    sim = tmp_path / "sim.mcap"
    record(SimTestBed.from_options(cycles=2, seed=2, sample_rate=20e3), sim, progress=False)
    orig = open_recording(sim)
    path = write_mf4(tmp_path / "run.mf4", orig)
    mapping = tmp_path / "map.toml"
    mapping.write_text(MAP)
    bad = bad_files(tmp_path, cls, ".mf4", mapping=mapping)
    bad.append((str(path), lambda: drain(cls, path)))  # no --map

    def check(blocks):  # the ADC codes of the simulated run, all of them
        got = np.concatenate([b.codes for b in blocks if isinstance(b, AnalogBlock)])
        assert np.array_equal(got, np.concatenate([b.codes for b in orig.blocks("/raw/adc")]))

    return Case(lambda: cls.from_options(path, mapping=mapping), bad, check)


@case("angle")
def angle_case(tmp_path, monkeypatch):
    import openpyxl

    cls = source_class("angle")
    path = tmp_path / "export.xlsx"
    wb = openpyxl.Workbook()
    theta = np.arange(-360.0, 360.0, 1.0)
    wb.active.append(["CA", "P1 c1", "P1 c2"])
    for th in theta:
        wb.active.append([float(th), 1.0 + np.exp(-(th / 30) ** 2), 1.1 + np.exp(-(th / 30) ** 2)])
    wb.save(path)
    mapping = tmp_path / "angle.toml"
    mapping.write_text('[angle]\ncolumn = "CA"\nspeed_rpm = 1200\n[angle.channels.p_cyl1]\ncolumns = "P1 c*"\n')

    def check(blocks):
        assert [len(b) for b in blocks] == [720, 720] and blocks[1].codes[0, 0] == pytest.approx(1.1)

    return Case(lambda: cls.from_options(path, mapping=mapping), bad_files(tmp_path, cls, ".xlsx", mapping=mapping),
                check)


@case("csv")
def csv_case(tmp_path, monkeypatch):
    from helpers.teeth import FS, tooth_signal

    cls = source_class("csv")
    x, t_true, _ = tooth_signal(4, revs=2)
    path = tmp_path / "scope.csv"
    np.savetxt(path, np.column_stack([np.arange(x.size) / FS, x]), delimiter=",", header="time_s,hall",
               comments="", fmt="%.9g")
    mapping = tmp_path / "hall.toml"
    mapping.write_text('[csv]\ntime_column = "time_s"\n\n[sampled.crank]\ncolumn = "hall"\n'
                       'kind = "teeth"\nlow = -0.5\nhigh = 0.5\nteeth = 60\nmissing = 2\n')

    def check(blocks):
        assert teeth_of(blocks)[0].size == t_true.size

    return Case(lambda: cls.from_options(path, mapping=mapping, block_s=0.01),
                bad_files(tmp_path, cls, ".csv", mapping=mapping), check)




def fake_nidaqmx(monkeypatch, periods_ticks=222_222, edges_per_read=7):
    """Stand-ins for the nidaqmx package and driver: each read returns fixed values."""

    class CounterReader:
        def __init__(self, stream):
            pass

        def read_many_sample_uint32(self, buf, number_of_samples_per_channel):
            buf[:] = periods_ticks

    class AnalogUnscaledReader(CounterReader):
        def read_int16(self, buf, number_of_samples_per_channel):
            buf[:] = np.arange(buf.shape[1]) % 1000

    def task(name):
        t = mock.MagicMock(name=name)
        t.in_stream.avail_samp_per_chan = edges_per_read
        return t

    module = mock.MagicMock(name="nidaqmx")
    module.Task.side_effect = task
    readers = types.SimpleNamespace(CounterReader=CounterReader, AnalogUnscaledReader=AnalogUnscaledReader)
    monkeypatch.setitem(sys.modules, "nidaqmx", module)
    monkeypatch.setitem(sys.modules, "nidaqmx.system", mock.MagicMock(name="nidaqmx.system"))
    monkeypatch.setitem(sys.modules, "nidaqmx.stream_readers", readers)


@case("nidaqmx")
def nidaqmx_case(tmp_path, monkeypatch):
    """Up to the driver: the configuration, the missing driver, and the read-to-block glue on a fake."""
    cls = source_class("nidaqmx")
    cfg = tmp_path / "daq.toml"
    cfg.write_text(DAQ_TOML)
    bad = []
    for kind, data in (("missing", None), ("garbage", GARBAGE), ("empty", b""),
                       ("invalid", DAQ_TOML.replace('role = "deg"', 'role = "degree"').encode())):
        path = tmp_path / f"{kind}_daq.toml"
        if data is not None:
            path.write_bytes(data)
        bad.append((str(path), lambda p=path: drain(cls, daq_config=p)))

    def make():
        fake_nidaqmx(monkeypatch)
        return cls.from_options(daq_config=cfg, duration=0.3)

    def check(blocks):  # 3 reads of 0.1 s: 3 x 7 periods per counter, 3 x 10 000 ADC rows
        counters = [b for b in blocks if isinstance(b, CounterBlock) and b.channel == "deg"]
        assert [b.first_edge for b in counters] == [0, 7, 14]
        np.testing.assert_allclose([b.time_s for b in counters], np.arange(3) * 7 * 222_222 / 80e6)
        assert [b.time_s for b in blocks if not isinstance(b, CounterBlock)] == [0.0, 0.1, 0.2]

    return Case(make, bad, check)


@pytest.fixture
def source_case(request, tmp_path, monkeypatch):
    name = request.param
    if name not in CASES:
        pytest.fail(f"source {name!r} is registered but tests/acquire/test_sources_contract.py has no case for it")
    return CASES[name](tmp_path, monkeypatch)


def signature_problems(cls) -> list:
    """Options that ``cls.from_options`` does not take, or takes with another default."""
    params = inspect.signature(cls.from_options).parameters
    out = []
    positional = [p for p in params.values() if p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD)]
    if bool(cls.suffixes) != bool(positional):
        out.append("a file source takes the path first, a live source no positional argument")
    for o in cls.options:
        p = params.get(o.keyword)
        if p is None:
            out.append(f"from_options takes no {o.keyword} ({o.flag})")
        elif p.default != o.default:
            out.append(f"{o.flag}: option default {o.default!r}, from_options default {p.default!r}")
    required = [p.name for p in params.values() if p.kind == p.KEYWORD_ONLY and p.default is p.empty]
    return out + [f"from_options requires {name}" for name in required]


def doc_row(cls) -> str:
    """The line of the source table in docs/importing.md for ``cls``."""
    reads = " ".join(f"`{s}`" for s in cls.suffixes) or f"live (`record --source {cls.name}`"
    if not cls.suffixes:
        reads += ", the default)" if cls.name == "sim" else ")"
    sections = ", ".join(f"`{s}`" for s in cls.metadata_sections)
    return f"| `{cls.name}` | {reads} | {sections} |"


def check_contract(cls, c: Case, tmp_path) -> list:
    """The block, metadata and error checks of one source; returns its blocks."""
    blocks = []
    out = tmp_path / "contract.mcap"
    with c.make() as src:
        meta = src.metadata()
        record(src, out, progress=False, listeners=[blocks.append])
    assert blocks, "the source yielded no block"
    assert {type(b) for b in blocks} <= set(BLOCK_TYPES)
    times = {}
    for b in blocks:
        times.setdefault(topic_for(b), []).append(b.time_s)
    for topic, t in times.items():
        assert np.all(np.isfinite(t)) and np.all(np.diff(t) >= 0), f"time runs backwards on {topic}"
    assert isinstance(meta, dict) and set(meta) == set(cls.metadata_sections)
    assert json.loads(json.dumps(meta, allow_nan=False)) == meta
    rec = open_recording(out)
    src_md = rec.metadata["source"]
    assert src_md["name"] == cls.name and set(src_md) <= {"name", "kind", "skip_tooth_beside_gap"}
    if "kind" in src_md:  # the declared kind (and a tooth wheel's gap tooth), which RecordingInfo reads
        from crankpress.recording.info import RecordingKind

        teeth = RecordingKind(src_md["kind"]).chain == "teeth"
        assert ("skip_tooth_beside_gap" in src_md) is teeth
        assert src_md.get("skip_tooth_beside_gap", cls.skip_tooth_beside_gap) is cls.skip_tooth_beside_gap
    assert sum(t.count for t in rec.topics()) == len(blocks)
    if c.check is not None:
        c.check(blocks)
    assert c.bad, "a case needs bad inputs"
    for needle, call in c.bad:
        with pytest.raises(SourceError) as err:
            call()
        assert needle in str(err.value), f"{err.value} does not name {needle}"
    return blocks


def test_the_registry_is_the_built_ins():
    assert list(SOURCES) == ["sim", "can", "can-log", "tdms", "mdf", "csv", "angle", "nidaqmx", "sim-teeth"]
    assert set(SOURCES) <= set(REGISTERED)


@pytest.mark.parametrize("name", REGISTERED)
def test_declaration(name):
    cls = available_sources()[name]
    assert check_source_class(cls, name) == []
    assert signature_problems(cls) == []
    if name in SOURCES:
        assert doc_row(cls) in DOC.read_text(), "docs/importing.md lists the source with its sections"


@pytest.mark.parametrize("source_case", REGISTERED, indirect=True)
@pytest.mark.slow
def test_contract(source_case, request, tmp_path):
    name = request.node.callspec.params["source_case"]
    check_contract(available_sources()[name], source_case, tmp_path)


def test_nidaqmx_without_the_driver_is_one_clear_error(tmp_path, monkeypatch):
    cfg = tmp_path / "daq.toml"
    cfg.write_text(DAQ_TOML)
    monkeypatch.setitem(sys.modules, "nidaqmx", None)
    with pytest.raises(SourceError, match=r"pip install 'crankpress\[nidaqmx\]'"):
        source_class("nidaqmx").from_options(daq_config=cfg)
    assert main(["record", "--source", "nidaqmx", "--daq-config", str(cfg), "-o", str(tmp_path / "x.mcap")]) == 2


def test_import_and_record_route_through_the_registry(tmp_path, capsys):
    assert source_for_file("RUN.BLF").name == "can-log" and source_for_file("a.tdms").name == "tdms"
    with pytest.raises(SourceError, match=r"x\.xyz: no source imports '\.xyz'; give a file of one of the "
                                          r"known suffixes: "
                                          r"\.asc \(can-log\), \.blf \(can-log\), \.csv \(csv\)"):
        source_for_file(tmp_path / "x.xyz")
    assert main(["import", str(tmp_path / "x.xyz"), "-o", str(tmp_path / "o.mcap")]) == 2
    assert "known suffixes" in capsys.readouterr().err
    assert main(["record", "--source", "tdms", "-o", str(tmp_path / "o.mcap")]) == 2
    assert "reads .tdms files" in capsys.readouterr().err
    assert main(["record", "--source", "nope", "-o", str(tmp_path / "o.mcap")]) == 2
    assert "unknown source 'nope'; choose one of: sim, can, can-log" in capsys.readouterr().err


# ---- sources added through the crankpress.sources entry-point group ----------------------

CLASH = '''
from crankpress.acquire.sources import Source


class CsvToo(Source):
    name = "csvtoo"
    suffixes = (".csv",)
    description = "claims a suffix a built-in has"
'''


def doc_plugin():
    """The example source of docs/importing.md and its entry-point line."""
    text = DOC.read_text().split("## Adding a source", 1)[1]
    code = re.search(r"```python\n(.*?)```", text, re.S).group(1)
    line = re.search(r'\[project\.entry-points\."crankpress\.sources"\]\n(.*?)\n', text).group(1)
    return code, line


@pytest.fixture
def plugins(tmp_path, monkeypatch):
    """The docs' example, plus broken entry points, installed as a dist-info on sys.path."""
    code, line = doc_plugin()
    site = tmp_path / "site"
    dist = site / "crankpress_ticks-0.1.dist-info"
    dist.mkdir(parents=True)
    (site / "ticks_source.py").write_text(code)
    (site / "clash_source.py").write_text(CLASH)
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: crankpress-ticks\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text(
        "[crankpress.sources]\n" + line.replace('"', "") + "\n"
        "broken = no_such_module_xyz:Nothing\n"
        "not-a-source = ticks_source:CounterBlock\n"
        "csv = ticks_source:TicksSource\n"
        "ticks2 = ticks_source:TicksSource\n"
        "csvtoo = clash_source:CsvToo\n")
    monkeypatch.syspath_prepend(str(site))
    refresh_sources()
    yield site
    sys.path.remove(str(site))
    for module in ("ticks_source", "clash_source"):
        sys.modules.pop(module, None)
    refresh_sources()


@pytest.mark.filterwarnings("ignore:loadtxt. input contained no data")
def test_entry_point_source_is_registered_beside_the_built_ins(plugins, tmp_path, capsys):
    with pytest.warns(SourceWarning) as caught:
        registry = available_sources()
    skipped = {re.match(r"crankpress\.sources entry point '([^']+)'", str(w.message)).group(1): str(w.message)
               for w in caught}
    assert set(skipped) == {"broken", "not-a-source", "csv", "ticks2", "csvtoo"}
    assert "No module named 'no_such_module_xyz'" in skipped["broken"]
    assert "not a subclass" in skipped["not-a-source"]
    assert "is a built-in source" in skipped["csv"]
    assert "registered as 'ticks2'" in skipped["ticks2"]
    assert "suffix .csv is imported by source 'csv'" in skipped["csvtoo"]
    assert list(registry) == [*SOURCES, "ticks"]
    assert registry["csv"].__module__ == "crankpress.acquire.csv_import"
    with pytest.raises(SourceError, match="entry point 'broken'"):
        source_class("broken")

    cls = registry["ticks"]
    assert check_source_class(cls, "ticks") == [] and signature_problems(cls) == []
    ticks = (np.arange(9000, dtype=np.uint64) * 222_222 + 2**32 - 10**6) % 2**32  # wraps once
    run = tmp_path / "run.ticks"
    np.savetxt(run, ticks, fmt="%d")
    c = Case(lambda: cls.from_options(run), bad_files(tmp_path, cls, ".ticks"))
    blocks = check_contract(cls, c, tmp_path)
    assert [b.first_edge for b in blocks] == [0, 3600, 7200]
    np.testing.assert_allclose([b.time_s for b in blocks], np.array([0, 3600, 7200]) * 222_222 / 80e6)

    out = tmp_path / "cli.mcap"
    assert main(["import", str(run), "-o", str(out), "-q", "--timebase-hz", "1e6"]) == 0
    rec = open_recording(out)
    assert rec.metadata["source"] == {"name": "ticks"}
    assert rec.metadata["ticks"] == {"file": "run.ticks", "timebase_hz": 1e6}
    got = rec.blocks("/raw/encoder/deg")
    assert np.array_equal(np.concatenate([b.ticks for b in got]), ticks.astype(np.uint32))
    assert got[1].time_s == pytest.approx(3600 * 222_222 / 1e6)
    capsys.readouterr()
    with pytest.raises(SystemExit):
        main(["import", "--help"])
    assert ".ticks (ticks)" in capsys.readouterr().out
