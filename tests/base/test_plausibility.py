"""Engine geometry within physical ranges: implausible values refused naming the key, every
engine of the simulator, the study, the docs and the test suite's own-data cases accepted."""

import sys

import pytest
from helpers.own_data_files import BED3_CFG, BENCH_CFG, SCOPE_CFG, doc_files

from crankpress.cli.study import sim_config
from crankpress.engine_description import EngineDescription, EngineFileError, EngineSource, load_engine
from crankpress.plausibility import GEOMETRY_RANGES, geometry_problem

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

GOOD = "[engine]\nbore_mm = 79.0\nstroke_mm = 76.5\nconrod_mm = 135.0\ncompression_ratio = 10.0\n"


@pytest.mark.parametrize("key, value, words", [
    ("bore_mm", "0.079", "bore_mm: a bore of 0.079 mm is outside 10 .. 1000 mm"),
    ("bore_mm", "1e300", "bore_mm: a bore of 1e+300 mm"),
    ("stroke_mm", "7.65", "stroke_mm: a stroke of 7.65 mm"),
    ("conrod_mm", "60.0", "conrod_mm: a con-rod of 60 mm is 1.57 crank radii"),
    ("compression_ratio", "2.0", "compression_ratio: a compression ratio of 2 is outside 4 .. 40"),
    ("compression_ratio", "100.0", "compression_ratio: a compression ratio of 100"),
])
def test_implausible_geometry_is_refused_naming_the_key(tmp_path, key, value, words):
    lines = [ln if not ln.startswith(key) else f"{key} = {value}" for ln in GOOD.splitlines()]
    (tmp_path / "e.toml").write_text("\n".join(lines) + "\n")
    with pytest.raises(EngineFileError, match="e.toml: \\[engine\\]: " + words.replace(".", "\\.")
                       .replace("(", "\\(").replace("+", "\\+")):
        load_engine(tmp_path / "e.toml")


def test_implausible_geometry_in_recording_metadata_is_refused():
    with pytest.raises(EngineFileError, match=r"engine: bore_m: a bore of 79000 mm is outside"):
        EngineDescription.from_metadata({"bore_m": 79.0}, source=EngineSource.RECORDING)


def test_every_engine_we_have_is_plausible():
    cfgs = [sim_config("default"), sim_config("b"), BED3_CFG, BENCH_CFG, SCOPE_CFG]
    for cfg in cfgs:
        g = cfg.engine.geometry()
        assert geometry_problem(g.bore_m * 1e3, g.stroke_m * 1e3, g.conrod_m * 1e3, g.compression_ratio) is None
    files = {**doc_files(), **doc_files("docs/engine.md")}
    with_engine = [t for t in files.values() if "[engine]" in t]
    doc = open("docs/engine.md", encoding="utf-8").read()
    with_engine += [b.split("```")[0] for b in doc.split("```toml\n")[1:] if "[engine]" in b.split("```")[0]]
    with_engine.append(EngineDescription().to_toml())  # what `crankpress engine-config` writes
    assert len(with_engine) >= 6
    for text in with_engine:
        data = tomllib.loads(text)
        tables = ("engine", "encoder", "pegging", "sensors", "operating_point")
        EngineDescription.from_tables({k: data[k] for k in tables if k in data}, "doc")


@pytest.mark.parametrize("bore_mm, stroke_mm, conrod_mm, cr", [
    (39.0, 32.0, 58.0, 8.0),  # a small garden-tool four-stroke (25 cc)
    (640.0, 900.0, 1900.0, 14.0),  # a large medium-speed marine four-stroke
    (960.0, 2500.0, 5500.0, 18.0),  # a large crosshead two-stroke's cylinder
    (82.0, 90.4, 145.0, 23.0),  # a passenger-car diesel
])
def test_engines_that_exist_are_within_the_ranges(bore_mm, stroke_mm, conrod_mm, cr):
    assert geometry_problem(bore_mm, stroke_mm, conrod_mm, cr) is None
    assert GEOMETRY_RANGES["bore_mm"][0] <= bore_mm <= GEOMETRY_RANGES["bore_mm"][1]
