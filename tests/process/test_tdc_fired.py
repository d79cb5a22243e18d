"""The TDC offset from fired cycles (`crankpress process` without a stated offset, `crankpress tdc --fired`)
and the per-cycle flags of figures that cannot be right."""

import re

import numpy as np
import pytest

from crankpress.acquire.capture import record
from crankpress.acquire.sim.config import SimConfig
from crankpress.acquire.sim.testbed import SimTestBed
from crankpress.cli import main
from crankpress.process.cycle_store import CylinderCycle
from crankpress.process.flags import cov_problem, cycle_flags
from crankpress.process.metrics import MetricsConfig
from crankpress.recording.blocks import CycleFlag, CycleMetrics
from crankpress.recording.reader import open_recording

#: Three cylinders, 999 cc, compression ratio 10.5 (not the simulator's default engine).
OTHER = {"engine": {"bore_m": 0.0719, "stroke_m": 0.082, "conrod_m": 0.1375, "compression_ratio": 10.5,
                    "n_cylinders": 3}, "crank_train": {"j0_kg_m2": 0.09}}
#: (index offset, speed, load, simulator overrides)
CASES = {"a": (-1.5, 1200.0, 15.0, {}), "b": (0.7, 2000.0, 30.0, OTHER), "c": (20.0, 1500.0, 8.0, OTHER)}


class UnstatedBed(SimTestBed):
    """The simulator without its declaration of where the index lies: a recording of an engine whose
    TDC offset nobody measured."""

    def metadata(self):
        md = super().metadata()
        del md["sensors"]["encoder"]["index_angle_deg"]
        return md


def _record(path, phi, rpm, load, over, motored=False, seed=3):
    cfg = SimConfig().replace(encoder={"index_angle_deg": phi}, adc={"sample_rate_hz": 25e3}, **over)
    if motored:
        cfg = cfg.replace(combustion={"motored": True})
    record(UnstatedBed(cfg, speed_rpm=rpm, load_nm=load, cycles=12, seed=seed), path, progress=False)


@pytest.fixture(scope="module")
def fired(tmp_path_factory):
    d = tmp_path_factory.mktemp("fired_tdc")
    for name, (phi, rpm, load, over) in CASES.items():
        _record(d / f"{name}.mcap", phi, rpm, load, over)
    return d


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(CASES))
def test_process_estimates_the_offset_from_fired_cycles(fired, name, capsys):
    phi = CASES[name][0]
    assert main(["process", str(fired / f"{name}.mcap"), "-o", str(fired / f"{name}_p.mcap"), "-q"]) == 0
    out = capsys.readouterr().out
    m = re.search(r"tdc_offset_deg = ([-+0-9.]+) deg \(median; spread ([0-9.]+) deg", out)
    assert m, out
    est, spread = float(m.group(1)), float(m.group(2))
    print(f"case {name}: truth {phi:+.2f}, estimate {est:+.2f}, spread {spread:.2f} deg")
    assert abs(est - phi) < 0.5 and spread < 2.0
    assert "crankpress tdc" in out and "--fired" in out and "polytropic compression" in out
    blocks = [b for b in open_recording(fired / f"{name}_p.mcap").blocks("/derived/cycles")
              if isinstance(b, CycleMetrics)]
    assert blocks and not any(b.flags & CycleFlag.TDC_UNKNOWN for b in blocks)
    assert "Pmax" in out and "TDC_UNKNOWN" not in out


@pytest.mark.slow
def test_tdc_fired_writes_the_engine_description(fired, capsys):
    assert main(["tdc", str(fired / "c.mcap"), "-o", str(fired / "c.toml")]) == 0  # automatic: no motored cycle
    out = capsys.readouterr().out
    assert "estimating from the fired cycles" in out
    found = float(re.search(r"tdc_offset_deg = ([-+0-9.]+)", (fired / "c.toml").read_text()).group(1))
    assert abs(found - 20.0) < 0.5


@pytest.mark.slow
def test_no_estimate_no_plain_figure(tmp_path, capsys):
    """Motored cycles, no stated offset: the fired method has nothing to fit, every figure is flagged and
    no Pmax or IMEP is printed as a result."""
    _record(tmp_path / "m.mcap", 5.0, 1500.0, 0.0, {}, motored=True)
    assert main(["process", str(tmp_path / "m.mcap"), "-o", str(tmp_path / "m_p.mcap"), "-q"]) == 0
    out = capsys.readouterr().out
    assert "none could be estimated" in out and "TDC_UNKNOWN" in out
    assert "no unflagged cylinder-cycle: no Pmax or IMEP printed" in out
    assert not re.search(r"Pmax [-0-9.]+ bar", out) and not re.search(r"IMEP [-0-9.]+ bar", out)
    blocks = [b for b in open_recording(tmp_path / "m_p.mcap").blocks("/derived/cycles")
              if isinstance(b, CycleMetrics)]
    assert blocks and all(b.flags & CycleFlag.TDC_UNKNOWN for b in blocks)


# ---- the flags, on constructed cycles ------------------------------------------------------------
def _cycle(p):
    th = np.round(np.arange(-360.0, 360.0 + 1e-9, 0.1), 1)
    return CylinderCycle(1, 1, 0.0, 0.0, th, p(th), th, p(th), np.zeros(3))


def _clean(th):
    return 1.0 + 30.0 * np.exp(-0.5 * ((th - 12.0) / 25.0) ** 2)


@pytest.mark.parametrize("trace, known, expect", [
    (_clean, True, 0),
    (_clean, False, CycleFlag.TDC_UNKNOWN),
    (lambda th: 1.0 - 0.4 * np.exp(-0.5 * (th / 25.0) ** 2), True, CycleFlag.PMAX_AT_PEGGING | CycleFlag.PMAX_AT_EDGE),
    (lambda th: 0.5 + 0.1 * np.exp(-0.5 * (th / 25.0) ** 2) + np.where(np.abs(th + 180.0) < 1.0, 1.0, 0.0),
     True, CycleFlag.PMAX_AT_PEGGING),
    (lambda th: 1.0 + 30.0 * np.exp(-0.5 * ((th - 200.0) / 40.0) ** 2), True, CycleFlag.PMAX_AT_EDGE),
], ids=["clean", "tdc unknown", "negative pmax", "below pegging", "peak outside window"])
def test_each_flag_on_a_constructed_cycle(trace, known, expect):
    assert cycle_flags([_cycle(trace)], MetricsConfig(), known) == [int(expect)]


def test_cov_problem():
    assert cov_problem([10.0, 10.5, 9.5]) is None
    assert "at or below 0" in cov_problem([-0.4, 0.1, -0.9])
    assert "above 100" in cov_problem([0.1, 5.0, 0.1, 0.05])
