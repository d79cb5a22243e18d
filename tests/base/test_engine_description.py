"""The engine description (core/engine.py) and the TDC offset in processing, against the
simulator's truth on a non-default engine with the index off the firing TDC."""

from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np
import pytest
from helpers.oracles_process import imep_bar

from crankpress.acquire.sim.config import SimConfig
from crankpress.acquire.sim.testbed import SimTestBed
from crankpress.cli.engine import resolve_for
from crankpress.engine import EngineGeometry
from crankpress.engine_description import (
    DEFAULT_ORIGIN,
    EngineDescription,
    EngineFileError,
    EngineSource,
    firing_order_to_tdc_deg,
    load_engine,
)
from crankpress.process.calibration import EncoderCalibration
from crankpress.process.pipeline import PipelineConfig, run
from crankpress.recording import blocks as B
from crankpress.recording.info import RecordingInfo

#: A different engine from the simulator's default (999 cc three-cylinder, 71.9 x 82 mm).
ENGINE = {"bore_m": 0.0719, "stroke_m": 0.082, "conrod_m": 0.1375, "compression_ratio": 10.5}


# ---- the description ---------------------------------------------------------------------------

def test_default_file_round_trips(tmp_path):
    path = tmp_path / "engine.toml"
    path.write_text(EngineDescription().to_toml())
    assert load_engine(path) == EngineDescription(origin=str(path))


def test_edited_file_round_trips_exactly(tmp_path):
    geo = EngineGeometry(0.0719, 0.082, 0.1375, 10.5, 4, (0.0, 540.0, 180.0, 360.0))
    desc = EngineDescription(geo, 0.73, (0.0, -0.2, 0.15, 0.4), 0.98, {"teeth": 60, "missing": 2},
                             {"method": "fixed", "intake_bdc_bar": 0.95},
                             {"p_cyl1": {"sensor": "Kistler 6125C", "unit_per_volt": 20.0}},
                             {"speed_rpm": 1200.0, "load_nm": 15.0}, "bed 3", "x")
    path = tmp_path / "bed3.toml"
    path.write_text(desc.to_toml())
    assert load_engine(path) == dataclasses.replace(desc, origin=str(path))
    # and through recording metadata (what it keeps of it)
    back = EngineDescription.from_metadata(desc.to_metadata())
    assert (back.geometry, back.tdc_offset_deg, back.cylinder_tdc_offset_deg, back.crankcase_pressure_bar,
            back.name) == (geo, 0.73, (0.0, -0.2, 0.15, 0.4), 0.98, "bed 3")


def test_firing_order_gives_the_firing_tdcs():
    # cylinder 1 at 0, the next in the firing order (3) at 180, then 4 at 360, 2 at 540
    assert firing_order_to_tdc_deg([1, 3, 4, 2]) == (0.0, 540.0, 180.0, 360.0)
    assert firing_order_to_tdc_deg([1, 2, 3]) == (0.0, 240.0, 480.0)
    assert firing_order_to_tdc_deg([1, 5, 3, 6, 2, 4]) == (0.0, 480.0, 240.0, 600.0, 120.0, 360.0)
    d = EngineDescription.from_tables({"engine": {"cylinders": 4, "firing_order": [1, 3, 4, 2]}}, "f.toml")
    assert d.geometry.firing_tdc_deg == (0.0, 540.0, 180.0, 360.0)
    d = EngineDescription.from_tables({"engine": {"cylinders": 4, "firing_order": [1, 3, 4, 2],
                                                  "firing_tdc_deg": [0, 540, 180, 360]}}, "f.toml")
    assert d.geometry.firing_tdc_deg == (0.0, 540.0, 180.0, 360.0)


@pytest.mark.parametrize("tables, names", [
    ({"engin": {}}, ["engin", "valid: engine, encoder"]),
    ({"engine": {"bore": 79.0}}, ["[engine]", "bore", "use one of:", "bore_mm"]),
    ({"engine": {"bore_mm": -79.0}}, ["[engine]", "bore_mm", "(0.0, inf)"]),
    ({"engine": {"bore_mm": "79"}}, ["[engine]", "bore_mm", "a number"]),
    ({"engine": {"compression_ratio": 1.0}}, ["compression_ratio", "(1.0, inf)"]),
    ({"engine": {"cylinders": 2.5}}, ["cylinders", "whole number"]),
    ({"engine": {"conrod_mm": 30.0}}, ["conrod_mm", "half the stroke"]),
    ({"engine": {"firing_order": [1, 2, 2]}}, ["firing_order", "every cylinder 1..3"]),
    ({"engine": {"firing_order": [2, 1, 3]}}, ["firing_order", "start with cylinder 1"]),
    ({"engine": {"cylinders": 3, "firing_order": [1, 3, 4, 2]}},
     ["firing_order", "the 3 cylinder numbers", "give them all (e.g. [1, 2, 3]), or correct cylinders"]),
    ({"engine": {"firing_order": [1, 3, 2], "firing_tdc_deg": [0, 240, 480]}},
     ["firing_order", "firing_tdc_deg", "give one of the two"]),
    ({"engine": {"firing_tdc_deg": [10, 240, 480]}}, ["firing_tdc_deg", "start with 0"]),
    ({"engine": {"firing_tdc_deg": [0, 240]}}, ["firing_tdc_deg", "list of 3 numbers"]),
    ({"engine": {"tdc_offset_deg": 400.0}}, ["tdc_offset_deg", "(-360.0, 360.0)"]),
    ({"engine": {"cylinder_tdc_offset_deg": [0.0, 45.0, 0.0]}}, ["cylinder_tdc_offset_deg[1]", "[-30.0, 30.0]"]),
    ({"engine": {"cylinder_tdc_offset_deg": [0.0, 0.1]}}, ["cylinder_tdc_offset_deg", "one per cylinder"]),
    ({"engine": {"crankcase_pressure_bar": 0.0}}, ["crankcase_pressure_bar"]),
    ({"encoder": {"ppr": 360, "teeth": 60}}, ["[encoder]", "not both"]),
    ({"encoder": {"pulses": 360}}, ["[encoder]", "pulses", "use one of: ppr, teeth, missing"]),
    ({"encoder": {"teeth": 60, "missing": 59}}, ["[encoder]", "missing"]),
    ({"pegging": {"method": "magic"}}, ["[pegging]", "magic", "auto, manifold, polytropic, fixed"]),
    ({"pegging": {"method": "fixed"}}, ["[pegging]", "intake_bdc_bar"]),
    ({"sensors": {"p_cyl1": {"gain": 2.0}}}, ["[sensors.p_cyl1]", "gain", "unit_per_volt"]),
    ({"operating_point": {"speed": 1200}}, ["[operating_point]", "speed", "speed_rpm"]),
    ({"operating_point": {"speed_rpm": -5.0}}, ["[operating_point]", "speed_rpm"]),
])
def test_every_invalid_key_is_refused_by_name(tables, names):
    with pytest.raises(EngineFileError) as exc:
        EngineDescription.from_tables(tables, "bed3.toml")
    msg = str(exc.value)
    assert msg.startswith("bed3.toml")
    for n in names:
        assert n in msg, (n, msg)


def test_unreadable_files_are_named(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[engine\nbore_mm = 1")
    with pytest.raises(EngineFileError, match="bad.toml: not valid TOML"):
        load_engine(bad)
    with pytest.raises(EngineFileError, match="missing.toml"):
        load_engine(tmp_path / "missing.toml")


def test_precedence_file_over_metadata_over_defaults():
    meta = {"engine": EngineDescription(EngineGeometry(**ENGINE), 1.1, source=EngineSource.RECORDING).to_metadata()}

    def resolve_engine(md, override=None):
        return resolve_for(md, override, warn=False)

    desc, note = resolve_engine({})
    assert desc.is_default and note == DEFAULT_ORIGIN
    desc, note = resolve_engine(meta)
    assert (desc.geometry.bore_m, desc.tdc_offset_deg, note) == (0.0719, 1.1, "the recording's metadata")
    override = EngineDescription(tdc_offset_deg=0.4, origin="/x/bed3.toml")
    desc, note = resolve_engine(meta, override)
    assert desc is override and note == "--engine bed3.toml (overrides the recording's metadata)"
    assert resolve_engine({}, override)[1] == "--engine bed3.toml"
    # a derived file processed with the defaults still has no description
    derived = {"engine": EngineDescription().to_metadata(), "provenance": {"engine": DEFAULT_ORIGIN}}
    assert resolve_engine(derived)[0].is_default
    cfg = PipelineConfig.for_recording(RecordingInfo.from_metadata(meta), kind="encoder")
    assert (cfg.geometry.bore_m, cfg.tdc_offset_deg) == (0.0719, 1.1)


def test_corrected_firing_tdcs_fold_cylinder_1_into_the_frame():
    d = EngineDescription(tdc_offset_deg=1.0, cylinder_tdc_offset_deg=(0.25, 0.5, -0.25))
    assert d.index_angle_deg == 0.75
    assert d.corrected_geometry().firing_tdc_deg == (0.0, 240.25, 479.5)
    cfg = PipelineConfig.for_recording(RecordingInfo.from_metadata({}), engine=d, kind="encoder")
    assert (cfg.index_angle_deg, cfg.firing_tdc_deg) == (0.75, (0.0, 240.25, 479.5))


# ---- the TDC offset in processing, against the simulator's truth ----------------------------------

@functools.cache
def _bed(index_deg: float, firing_tdc_deg=(0.0, 240.0, 480.0), seed: int = 3):
    """Blocks, metadata and test bed of a short run of the non-default engine, index at ``index_deg``."""
    cfg = SimConfig().replace(engine={**ENGINE, "firing_tdc_deg": firing_tdc_deg},
                              crank_train={"j0_kg_m2": 0.09}, encoder={"index_angle_deg": index_deg},
                              adc={"sample_rate_hz": 50e3})
    tb = SimTestBed(cfg, speed_rpm=1500.0, load_nm=12.0, cycles=10, seed=seed)
    return tuple(tb.blocks()), tb.metadata(), tb


def _process(blocks, metadata, **engine_changes):
    """The chain over the blocks with the recording's engine section (as imported: no offset),
    changed by ``engine_changes``; the true mark angles as the calibration."""
    te = next(b for b in blocks if isinstance(b, B.TruthEncoder))
    cal = EncoderCalibration(mark_deg=np.asarray(te.mark_deg, dtype=np.float64), source="truth")
    desc = dataclasses.replace(EngineDescription.from_metadata(metadata["engine"]), **engine_changes)
    return list(run(blocks, PipelineConfig.for_recording(
        RecordingInfo.from_metadata({}), engine=desc, kind="encoder", calibration=cal)))


def _errors(out, truth, n_cyl=3):
    """Per cylinder: mean angle-of-Pmax error (deg), max |Pmax error| and max |net IMEP error| (relative)."""
    rows = {c: [] for c in range(1, n_cyl + 1)}
    for m in out:
        if isinstance(m, B.CycleMetrics) and (m.cycle, m.cylinder) in truth:
            t = truth[(m.cycle, m.cylinder)]
            rows[m.cylinder].append((m.theta_pmax_deg - t.theta_pmax_deg, m.pmax_bar / t.pmax_bar - 1.0,
                                     m.imep_net_bar / t.imep_net_bar - 1.0))
    res = {}
    for c, r in rows.items():
        r = np.array(r)
        assert r.shape[0] >= 7, f"cylinder {c}: only {r.shape[0]} cycles compared"
        res[c] = (float(r[:, 0].mean()), float(np.abs(r[:, 1]).max()), float(np.abs(r[:, 2]).max()))
    return res


def _truth(blocks):
    return {(b.cycle, b.cylinder): b for b in blocks if isinstance(b, B.TruthCycle)}


@pytest.mark.parametrize("phi", [-1.7, 0.3, 2.0, 95.0])
def test_tdc_offset_puts_every_figure_on_truth(phi):
    blocks, md, _ = _bed(phi)
    truth = _truth(blocks)
    for c, (bias, pmax, imep) in _errors(_process(blocks, md, tdc_offset_deg=phi), truth).items():
        assert abs(bias) < 0.1, (phi, c, bias)
        assert pmax < 0.002, (phi, c, pmax)
        assert imep < 0.005, (phi, c, imep)
    # without the offset every angle is early by phi (so the comparison above can fail)
    for c, (bias, _, imep) in _errors(_process(blocks, md), truth).items():
        assert abs(bias + phi) < 0.1, (phi, c, bias)
        if abs(phi) > 1.0 and abs(phi) < 10.0:
            assert imep > 0.02, (phi, c, imep)


def test_kinematics_are_in_the_convention_frame():
    phi = 2.0
    blocks, md, _ = _bed(phi)
    tk = [b for b in blocks if isinstance(b, B.TruthKinematics)]
    th_true = tk[0].theta0_deg + tk[0].step_deg * np.arange(sum(len(b.t_s) for b in tk))
    t_true = np.concatenate([b.t_s for b in tk])
    for offset, want_dt in ((phi, 0.0), (0.0, -phi)):
        kin = [d for d in _process(blocks, md, tdc_offset_deg=offset) if isinstance(d, B.Kinematics)]
        th = np.concatenate([(k.first_index + np.arange(len(k))) * k.step_deg + k.frame_offset_deg for k in kin])
        t = np.concatenate([k.t_s for k in kin])
        omega = np.interp(t, t_true, np.gradient(th_true, t_true))
        # the angle the truth has at the time the derived block gives for each grid angle
        d_deg = np.interp(t, t_true, th_true) - th
        assert abs(float(np.median(d_deg)) - (-want_dt)) < 0.01, (offset, np.median(d_deg))
        assert float(np.std(d_deg)) < 0.01
        assert omega.mean() > 0


def test_per_cylinder_tdc_correction_off_the_grid():
    """Cylinder 2 fires 0.37 deg late (not on the 0.1 deg fine grid): with the correction its
    figures match the truth; without it its angles are 0.37 deg late, the others unchanged."""
    phi, late = 0.3, 0.37
    blocks, md, tb = _bed(phi, (0.0, 240.0 + late, 480.0))
    # the truth of every cycle (the /truth/ blocks hold only firing TDCs on the 1 deg truth grid)
    truth = {(k, c + 1): B.TruthCycle(k, c + 1, math.nan, *v[:5], *v[5:8], math.nan)
             for (k, c), v in tb._cycle_truth.items()}
    nominal = EngineGeometry(**ENGINE)  # the description: firing TDCs 0, 240, 480 + corrections
    out = _process(blocks, md, geometry=nominal, tdc_offset_deg=phi, cylinder_tdc_offset_deg=(0.0, late, 0.0))
    for c, (bias, pmax, imep) in _errors(out, truth).items():
        assert abs(bias) < 0.1 and pmax < 0.002 and imep < 0.005, (c, bias, pmax, imep)
    fired = {m.cycle: m.firing_tdc_deg for m in out if isinstance(m, B.CycleMetrics) and m.cylinder == 2}
    assert all(abs((a - 240.0 - late) % 720.0) < 1e-9 for a in fired.values())
    plain = _errors(_process(blocks, md, geometry=nominal, tdc_offset_deg=phi), truth)
    assert abs(plain[2][0] - late) < 0.05 and plain[2][2] > 0.01
    assert abs(plain[1][0]) < 0.1 and abs(plain[3][0]) < 0.1


def test_imep_of_an_off_grid_window_matches_numpy():
    """The cycle window of a firing TDC between grid points: net IMEP equals the trapezoid
    over the window's own local angles (a NumPy reference on the same samples)."""
    from crankpress.process.cycles import _grid_offset_deg, _local_grid

    # the grid point nearest 240.37 deg is 240.4: the window's local angles run 0.03 deg late
    assert _grid_offset_deg(240.37, 0.1) == pytest.approx(0.03, abs=1e-9)
    assert _grid_offset_deg(240.0, 0.1) == 0.0
    th = _local_grid(0.1, 7201, _grid_offset_deg(240.37, 0.1))
    assert th[3600] == pytest.approx(0.03, abs=1e-9) and th[0] == pytest.approx(-359.97, abs=1e-9)
    geo = EngineGeometry(**ENGINE)
    p = 1.0 + 40.0 * np.exp(-((th - 12.0) / 25.0) ** 2)
    ref = float(np.sum(0.5 * (p[1:] + p[:-1]) * np.diff(geo.cylinder_volume_m3(th))) / geo.swept_volume_m3)
    assert imep_bar(th, p, geo, -361.0, 361.0) == pytest.approx(ref, rel=1e-12)


def test_docs_example_loads_and_every_key_is_documented(tmp_path):
    import re
    from pathlib import Path

    from crankpress import engine_description as E

    doc = (Path(__file__).resolve().parents[2] / "docs" / "engine.md").read_text()
    example = re.search(r"## The file\n\n```toml\n(.*?)```", doc, re.S).group(1)
    (tmp_path / "bed3.toml").write_text(example)
    d = load_engine(tmp_path / "bed3.toml")
    assert (d.geometry.bore_m, d.tdc_offset_deg, d.cylinder_tdc_offset_deg) == (0.0719, 0.6, (0.0, 0.1, -0.05))
    keys = (E._ENGINE_KEYS + E._ENCODER_KEYS + E._PEGGING_KEYS + E._SENSOR_KEYS + E._OPERATING_KEYS)
    for key in keys:
        assert f"`{key}`" in doc, key


def test_test_point_text_measures_the_speed_when_unknown():
    from crankpress.cli.model import test_point_text
    from crankpress.process.dataset import CycleSet

    n = 720
    omega = np.full((2, n), 1234.5 * 2.0 * math.pi / 60.0)
    z = np.zeros((2, n))
    cs = CycleSet(np.arange(2), z, omega, z, z, np.zeros((2, n, 3)), {})
    assert test_point_text(cs) == "1234 rpm measured, ? Nm" or test_point_text(cs) == "1235 rpm measured, ? Nm"
    cs = CycleSet(np.arange(2), z, omega, z, z, np.zeros((2, n, 3)), {},
                  metadata={"test_point": {"speed_rpm": 1200.0, "load_nm": 15.0}})
    assert test_point_text(cs) == "1200 rpm, 15 Nm"


def test_physical_inverse_keeps_its_engine():
    from crankpress.model.baselines import PhysicalInverse

    geo = EngineDescription(EngineGeometry(**ENGINE), cylinder_tdc_offset_deg=(0.0, 0.4, 0.0)).corrected_geometry()
    rng = np.random.default_rng(5)
    alpha, p = rng.standard_normal((6, 720, 1)) * 300.0, 1.0 + rng.random((6, 720)) * 30.0
    inv = PhysicalInverse(geometry=geo).fit(alpha, p)
    back = PhysicalInverse.from_dict(json_round_trip(inv.to_dict()))
    assert back.geometry == geo and back.geometry.firing_tdc_deg == (0.0, 240.4, 480.0)
    np.testing.assert_array_equal(back.predict(alpha), inv.predict(alpha))
    # the lever arm is the 999 cc engine's, not the default's
    s_own, _ = inv._lever_m3(720)
    s_default, _ = PhysicalInverse()._lever_m3(720)
    assert abs(np.abs(s_own).max() / np.abs(s_default).max() - (0.0719**2 * 0.041) / (0.079**2 * 0.03825)) < 0.01


def json_round_trip(doc):
    import json

    return json.loads(json.dumps(doc))


@pytest.mark.slow
def test_four_cylinders_firing_1_3_4_2():
    """A 4-cylinder engine described by its firing order (TDCs 0, 540, 180, 360: not ascending)."""
    phi = 0.8
    cfg = SimConfig().replace(engine={**ENGINE, "n_cylinders": 4, "firing_tdc_deg": (0.0, 540.0, 180.0, 360.0)},
                              encoder={"index_angle_deg": phi},
                              adc={"sample_rate_hz": 50e3, "channels": ("p_cyl1", "p_cyl2", "p_cyl3", "p_cyl4",
                                                                         "p_man")})
    tb = SimTestBed(cfg, speed_rpm=1500.0, load_nm=12.0, cycles=10, seed=4)
    blocks = list(tb.blocks())
    desc = EngineDescription.from_tables({"engine": {"bore_mm": 71.9, "stroke_mm": 82.0, "conrod_mm": 137.5,
                                                     "compression_ratio": 10.5, "cylinders": 4,
                                                     "firing_order": [1, 3, 4, 2], "tdc_offset_deg": phi}},
                                         "4cyl.toml")
    assert desc.geometry == EngineGeometry(**{**ENGINE, "n_cylinders": 4, "firing_tdc_deg": (0.0, 540.0, 180.0,
                                                                                              360.0)})
    te = next(b for b in blocks if isinstance(b, B.TruthEncoder))
    cal = EncoderCalibration(mark_deg=np.asarray(te.mark_deg, dtype=np.float64), source="truth")
    out = list(run(blocks, PipelineConfig.for_recording(
        RecordingInfo.from_metadata({}), engine=desc, kind="encoder", calibration=cal)))
    for c, (bias, pmax, imep) in _errors(out, _truth(blocks), n_cyl=4).items():
        assert abs(bias) < 0.1 and pmax < 0.002 and imep < 0.005, (c, bias, pmax, imep)


@pytest.mark.parametrize("n_cyl,tdc", [(3, (0.0, 240.0, 480.0)), (4, (0.0, 180.0, 540.0, 360.0)),
                                       (2, (0.0, 270.0))])
def test_firing_phase_inputs_follow_the_engines_firing_tdcs(n_cyl, tdc):
    """The phase inputs (model input names phase_sin / phase_cos): angle from the nearest firing
    TDC of any cylinder, against a brute-force loop over the samples; their period is 720 / n (the
    owner window of the scores is the smallest firing interval: 270 deg on the V-twin)."""
    from crankpress.model.workflow import input_arrays
    from crankpress.process.dataset import CycleSet

    theta = -90.0 + 0.5 * np.arange(2 * 1440, dtype=np.float64).reshape(2, 1440) + 720.0 * 3
    z = np.zeros_like(theta)
    meta = {"engine": {"bore_m": 0.08, "stroke_m": 0.08, "conrod_m": 0.14, "compression_ratio": 10.0,
                       "n_cylinders": n_cyl, "firing_tdc_deg": list(tdc)}}
    cs = CycleSet(np.arange(2), theta, z, z, z, np.zeros((2, 1440, n_cyl)), {}, metadata=meta)
    local = cs.firing_local_deg()
    for (i, j), th in np.ndenumerate(theta[:, ::97]):
        expect = min((((th - t + 360.0) % 720.0) - 360.0 for t in tdc), key=abs)
        assert local[i, j * 97] == pytest.approx(expect, abs=1e-9), th
    w = 720.0 / n_cyl
    assert cs.mean_firing_interval_deg == w
    assert cs.owner_window_deg == (270.0 if tdc == (0.0, 270.0) else w)
    u = input_arrays(cs, ("phase_sin", "phase_cos"))
    np.testing.assert_allclose(u[..., 0], np.sin(2 * np.pi * local / w), atol=1e-12)
    np.testing.assert_allclose(u[..., 1], np.cos(2 * np.pi * local / w), atol=1e-12)
    at_tdc = np.isclose(local, 0.0)
    assert at_tdc.sum() == 2 * n_cyl  # every firing TDC of the two cycles lies on the 0.5-deg grid
    assert np.allclose(u[..., 1][at_tdc], 1.0)


def test_engine_as_processed_and_the_plain_engine():
    """A recording's section carries the source; the plain engine (a model's validity range,
    comparisons between recordings) does not, so equal engines from different places are equal.
    The section holds the offset the chain processed with, and none where it knew none."""
    from crankpress.process.offline import engine_as_processed

    a = EngineDescription(EngineGeometry(**ENGINE), source=EngineSource.MAPPING)
    b = EngineDescription(EngineGeometry(**ENGINE), source=EngineSource.ENGINE_FILE)
    assert a.to_metadata() == b.to_metadata() and "source" not in a.to_metadata()
    assert "tdc_offset_deg" not in a.to_metadata()
    assert a.to_metadata(with_source=True)["source"] == "mapping"
    assert EngineDescription.from_metadata(a.to_metadata(with_source=True)).source is EngineSource.MAPPING
    enc = engine_as_processed(a, PipelineConfig(kind="encoder", tdc_offset_deg=0.45))
    teeth = engine_as_processed(a, PipelineConfig(kind="teeth", tdc_offset_deg=None))
    assert (enc["tdc_offset_deg"], enc["source"]) == (0.45, "mapping") and "tdc_offset_deg" not in teeth
    known = dataclasses.replace(a, tdc_offset_deg=1.35)
    assert engine_as_processed(known, PipelineConfig(kind="teeth", tdc_offset_deg=1.35))["tdc_offset_deg"] == 1.35
