"""`crankpress view FILE -o FILE.rrd` of engines other than the simulator's default: a 36-2-1 tooth wheel on a
four-cylinder engine (its raw tooth periods on the Raw tab), six cylinders and one cylinder on an encoder
(an entity per cylinder, no more). Each .rrd passes `rerun rrd verify`."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rerun")
from rerun.chunk import RrdReader

from crankpress.acquire.capture import record
from crankpress.acquire.sim.config import SimConfig
from crankpress.acquire.sim.teeth_source import SimTeethSource
from crankpress.acquire.sim.testbed import SimTestBed
from crankpress.cli import main
from crankpress.recording.reader import open_recording
from crankpress.viz import paths as P

FOUR = SimConfig().replace(engine={"n_cylinders": 4, "firing_tdc_deg": (0.0, 540.0, 180.0, 360.0)},
                           adc={"channels": ("p_cyl1", "p_cyl2", "p_cyl3", "p_cyl4", "p_man")})
SIX = SimConfig().replace(engine={"n_cylinders": 6, "firing_tdc_deg": (0.0, 480.0, 240.0, 600.0, 120.0, 360.0)},
                          encoder={"index_angle_deg": 7.5},
                          adc={"channels": ("p_cyl1", "p_cyl2", "p_cyl3", "p_cyl4", "p_cyl5", "p_cyl6")})
ONE = SimConfig().replace(engine={"n_cylinders": 1, "firing_tdc_deg": (0.0,)}, adc={"channels": ("p_cyl1", "p_man")})


@pytest.fixture(autouse=True)
def own_rerun_folders(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "xdg-config"))
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path / "xdg-data"))


def _view(src: Path, tmp_path: Path) -> tuple[Path, dict]:
    out = tmp_path / f"{src.stem}.rrd"
    assert main(["view", str(src), "-o", str(out), "--adc-stride", "20", "-q"]) == 0
    res = subprocess.run([str(Path(sys.executable).with_name("rerun")), "rrd", "verify", str(out)],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    values: dict[str, list] = {}
    for chunk in RrdReader(out).stream():
        if chunk.is_static:
            values.setdefault(chunk.entity_path, [])
            continue
        batch = chunk.to_record_batch()
        got = [v[0] for v in batch.column("Scalars:scalars").to_pylist()] if "Scalars:scalars" in batch.schema.names \
            else [None] * batch.num_rows
        values.setdefault(chunk.entity_path, []).extend(got)
    return out, values


def test_a_tooth_wheel_recording_shows_its_raw_tooth_periods(tmp_path):
    """Before: the Raw tab of a tooth-wheel recording had no crank signal at all (the ToothBlocks were not
    logged; its encoder view stayed empty). Now /raw/teeth/crank/period_ticks holds every period between
    consecutive teeth as latched, the gap's the long one."""
    src = tmp_path / "teeth 36-2-1.mcap"
    record(SimTeethSource(SimTestBed(config=FOUR, speed_rpm=1400, load_nm=14, cycles=6, seed=8),
                          crank_wheel="36-2-1", first_tooth_deg=41.0), src, progress=False)
    _, logged = _view(src, tmp_path)
    blocks = open_recording(src).blocks("/raw/teeth/crank")
    assert [b.first_tooth for b in blocks[1:]] == [a.first_tooth + len(a.ticks) for a in blocks[:-1]]  # no hole
    ticks = np.concatenate([b.ticks for b in blocks]).astype(np.int64)
    want = np.diff(ticks) % (1 << blocks[0].bits)
    np.testing.assert_array_equal(logged[P.raw_tooth_period("crank")], want)
    gap = np.concatenate([b.gap for b in blocks])[1:].astype(bool)
    median = np.median(want)
    assert gap.sum() >= 5 and np.all(want[gap] > 1.5 * median) and np.all(want[~gap] < 2.5 * median)
    assert not any(p.startswith(P.RAW_ENCODER) for p in logged)
    assert {P.cylinder_pressure(k) for k in (1, 2, 3, 4)} <= set(logged)
    assert P.cylinder_pressure(5) not in logged


def test_the_raw_tab_shows_the_crank_signal_the_recording_has():
    from crankpress.viz.blueprint import build_blueprint

    def origins(item) -> set:
        found = {str(item.origin)} if hasattr(item, "origin") else set()
        for child in getattr(item, "contents", None) or []:
            found |= origins(child)
        return found

    def raw_origins(**kw) -> set:
        return origins(build_blueprint(**kw).root_container) & {P.RAW_TEETH, P.RAW_ENCODER}

    assert raw_origins(teeth=True) == {P.RAW_TEETH}
    assert raw_origins() == {P.RAW_ENCODER}


@pytest.mark.parametrize("config, n", [(SIX, 6), (ONE, 1)], ids=["six", "one"])
def test_an_encoder_engine_gets_one_entity_a_cylinder(tmp_path, config, n):
    src = tmp_path / f"{n} cylinders.mcap"
    record(SimTestBed(config=config, speed_rpm=2100, load_nm=18, cycles=6, seed=n), src, progress=False)
    _, logged = _view(src, tmp_path)
    for k in range(1, n + 1):
        assert {P.cylinder_pressure(k), P.cycle_metric(k, "pmax_bar"), P.heat_release(k)} <= set(logged), k
    assert P.cylinder_pressure(n + 1) not in logged and P.cycle_metric(n + 1, "pmax_bar") not in logged
    assert P.raw_encoder_period("deg") in logged and not any(p.startswith(P.RAW_TEETH) for p in logged)
    assert all(np.isfinite(v) for v in logged[P.cycle_metric(n, "pmax_bar")])
