"""Pressure channels on other cylinders than their names say (swapped at the amplifier), or a firing
order stated wrong: every per-cylinder figure is then wrong, and the one warning ``process`` gave sent the
user to measure the TDC offset again (``the stated tdc_offset_deg = +0.00 deg disagrees with the
fired-cycle estimate +119.60 deg``), which would have made it worse. ``process`` now places each channel's
peak against the first channel's and names the firing order the pressures show (simulator truth: the
recording's own firing order)."""

from __future__ import annotations

import pytest

from crankpress.acquire.capture import record
from crankpress.acquire.sim.config import SimConfig
from crankpress.acquire.sim.testbed import SimTestBed
from crankpress.process.offline import process_file

FOUR = {"engine": {"bore_m": 0.0805, "stroke_m": 0.0882, "conrod_m": 0.1436, "compression_ratio": 10.3,
                   "n_cylinders": 4, "firing_tdc_deg": (0.0, 540.0, 180.0, 360.0)},  # firing order 1-3-4-2
        "crank_train": {"j0_kg_m2": 0.14}, "adc": {"channels": ("p_cyl1", "p_cyl2", "p_cyl3", "p_cyl4", "p_man")}}
TWIN = {"engine": {"n_cylinders": 2, "firing_tdc_deg": (0.0, 270.0)},
        "adc": {"channels": ("p_cyl1", "p_cyl2", "p_man")}}


def _engine_file(path, cfg: SimConfig, firing_tdc_deg) -> None:
    e = cfg.engine
    path.write_text(f"[engine]\nbore_mm = {e.bore_m * 1e3:g}\nstroke_mm = {e.stroke_m * 1e3:g}\n"
                    f"conrod_mm = {e.conrod_m * 1e3:g}\ncompression_ratio = {e.compression_ratio:g}\n"
                    f"cylinders = {e.n_cylinders}\nfiring_tdc_deg = {list(firing_tdc_deg)}\n"
                    f"tdc_offset_deg = {cfg.encoder.index_angle_deg:g}\n")


@pytest.mark.parametrize(("engine", "rpm", "stated", "implied"), [
    (FOUR, 3000.0, (0.0, 180.0, 360.0, 540.0), "= [0, 540, 180, 360] matches"),  # 1-2-3-4 stated for 1-3-4-2
    (TWIN, 1500.0, (0.0, 450.0), "= about [0, 270] matches"),  # the V-twin's channels swapped: 450 for 270
], ids=["4cyl-order-1234", "vtwin-swapped"])
def test_a_wrong_channel_order_is_named_with_the_order_the_pressures_show(tmp_path, engine, rpm, stated, implied):
    cfg = SimConfig().replace(**engine)
    raw = tmp_path / "raw.mcap"
    record(SimTestBed(cfg, speed_rpm=rpm, load_nm=15.0, cycles=24, seed=3), raw, progress=False)
    wrong, right = tmp_path / "wrong.toml", tmp_path / "right.toml"
    _engine_file(wrong, cfg, stated)
    _engine_file(right, cfg, cfg.engine.firing_tdc_deg)
    summary = process_file(raw, tmp_path / "w.mcap", engine=wrong, engine_override=True)
    order = [w for w in summary.warnings if "do not peak in the stated firing order" in w]
    assert len(order) == 1, summary.warnings
    assert implied in order[0].replace("\n", " ")
    assert not [w for w in summary.warnings if "disagrees with the fired-cycle estimate" in w]  # not the TDC
    summary = process_file(raw, tmp_path / "r.mcap", engine=right, engine_override=True)
    assert not [w for w in summary.warnings if "do not peak" in w or "disagrees" in w], summary.warnings


def test_tdc_fired_measures_no_offset_from_channels_out_of_order(tmp_path):
    """``crankpress tdc --fired`` on the same mistake wrote an offset of -120 deg (the estimate of cylinder
    1's TDC from cycles of the wrong cylinders); it now says why it measures none, and so does
    ``crankpress tdc`` on motored cycles."""
    from crankpress.engine_description import load_engine
    from crankpress.process.tdc import TdcError, find_fired_tdc_offset, find_tdc_offset

    cfg = SimConfig()
    raw, wrong = tmp_path / "raw.mcap", tmp_path / "wrong.toml"
    record(SimTestBed(cfg, speed_rpm=1500.0, load_nm=15.0, cycles=24, seed=3), raw, progress=False)
    _engine_file(wrong, cfg, (0.0, 480.0, 240.0))
    res = find_fired_tdc_offset(raw, engine=load_engine(wrong))
    assert res.channel_order is not None and "= [0, 240, 480] matches" in res.channel_order.replace("\n", " ")
    assert "do not peak in the stated firing order" in (res.usable() or "")
    right = tmp_path / "right.toml"
    _engine_file(right, cfg, cfg.engine.firing_tdc_deg)
    motored = tmp_path / "motored.mcap"  # `crankpress tdc` on motored cycles refuses alike
    record(SimTestBed(cfg, speed_rpm=1000.0, cycles=16, seed=3, mode="motored"), motored, progress=False)
    with pytest.raises(TdcError, match="do not peak in the stated firing order"):
        find_tdc_offset(motored, engine=load_engine(wrong))
    assert abs(find_tdc_offset(motored, engine=load_engine(right)).offset_deg - cfg.encoder.index_angle_deg) < 0.3
    res = find_fired_tdc_offset(raw, engine=load_engine(right))
    assert res.channel_order is None and res.usable() is None
    assert abs(res.offset_deg - cfg.encoder.index_angle_deg) < 0.5
