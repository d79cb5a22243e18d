"""A pegging reference in the wrong unit (a manifold channel in kPa read as bar), a fixed BDC pressure
entered wrong, or a relative piezo trace kept as absolute moved every Pmax by tens of bar with no word:
p_man scaled 100 times read Pmax 64.5 bar for 18.5. ``process`` checks the pegged pressure at intake BDC
against what an intake holds and names what to check for the pegging used (simulator truth: its manifold
pressure is 0.3-0.8 bar absolute)."""

from __future__ import annotations

import pytest

from crankpress.acquire.capture import record
from crankpress.acquire.sim.config import SimConfig
from crankpress.acquire.sim.testbed import SimTestBed
from crankpress.process.offline import process_file


@pytest.fixture(scope="module")
def raw(tmp_path_factory):
    path = tmp_path_factory.mktemp("bdc") / "raw.mcap"
    record(SimTestBed(SimConfig(), speed_rpm=1300.0, load_nm=12.0, cycles=12, seed=5), path, progress=False)
    return path


@pytest.mark.parametrize(("engine", "pegging", "names"), [
    ("", "auto", None),
    ("[sensors.p_man]\nunit_per_volt = 25.0\n", "auto", "check the unit and scaling of p_man"),  # 0.25 bar/V
    ('[pegging]\nmethod = "fixed"\nintake_bdc_bar = 20.0\n', "auto", "check [pegging] intake_bdc_bar"),
    ("", "absolute", "check the channel's offset (unit_offset) and that its sensor is absolute"),
], ids=["manifold", "manifold-in-kPa", "fixed-20-bar", "relative-kept-as-absolute"])
def test_an_implausible_pressure_at_intake_bdc_is_named(tmp_path, raw, engine, pegging, names):
    path = tmp_path / "e.toml"
    path.write_text("[engine]\ntdc_offset_deg = 0.0\n" + engine)
    summary = process_file(raw, tmp_path / "out.mcap", engine=path, pegging_method=pegging)
    said = [w for w in summary.warnings if "pressure at intake BDC reads" in w]
    if names is None:
        assert said == []
    else:
        assert len(said) == 1 and names in said[0].replace("\n", " "), summary.warnings
