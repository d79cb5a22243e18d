"""Partial indication (pressure on a subset of cylinders) and pegging without a manifold
channel: a simulated four-cylinder engine with cylinder 1 indicated only, two of three
cylinders, drifting sensors, the three pegging methods, their kernels against NumPy."""

from __future__ import annotations

import functools

import numpy as np
import pytest
import scipy.optimize
from helpers.processing import split_blocks

from crankpress.acquire.capture import record
from crankpress.acquire.sim.config import SimConfig
from crankpress.acquire.sim.testbed import SimTestBed
from crankpress.cli import main
from crankpress.conventions import cycle_start_deg
from crankpress.process.dataset import cycle_set, load_cycles
from crankpress.process.merging import _merge_owner
from crankpress.process.offline import process_recording
from crankpress.process.pegging import N_FIT_RANGE, _knot_fixed, _knot_polytropic
from crankpress.process.pipeline import PipelineConfig, PressureChannelError, run
from crankpress.recording import blocks as B
from crankpress.recording.info import RecordingInfo
from crankpress.recording.reader import open_recording

#: A 1.33 l four-cylinder (firing order 1-3-4-2), not the simulator's default engine.
ENGINE4 = {"n_cylinders": 4, "firing_tdc_deg": (0.0, 540.0, 180.0, 360.0), "bore_m": 0.0719, "stroke_m": 0.082,
           "conrod_m": 0.1375, "compression_ratio": 10.5}
#: A three-cylinder of other geometry.
ENGINE3 = {"bore_m": 0.0719, "stroke_m": 0.082, "conrod_m": 0.1375, "compression_ratio": 10.5}
#: Real-world imperfections: counters that wrap 32 bits within the record, more noise and drift.
WRAP = {"start_ticks": 2**32 - 3_000_000}
POLY_N = 1.32  # the pegging's default exponent (the simulated gas compresses with 1.34 below)


def sim_config(engine, channels, *, drift=0.1, noise=0.03, n_gas=1.34):
    return SimConfig().replace(engine=engine, crank_train={"j0_kg_m2": 0.09}, counters=WRAP,
                               combustion={"polytropic_n": n_gas},
                               pressure_sensor={"drift_sigma_bar_per_s": drift, "noise_bar": noise},
                               adc={"channels": channels, "sample_rate_hz": 50_000.0})


@functools.cache
def four_cylinder_file(tmp):
    """Cylinder 1 of four indicated, no manifold channel, 1500 rpm 15 Nm: raw and processed files."""
    from pathlib import Path

    d = Path(tmp)
    raw, out = d / "partial4.mcap", d / "partial4_processed.mcap"
    record(SimTestBed(config=sim_config(ENGINE4, ("p_cyl1",)), speed_rpm=1500, load_nm=15, cycles=14, seed=3),
           raw, progress=False)
    summary = process_recording(raw, out, progress=False)
    return raw, out, summary


@pytest.fixture(scope="module")
def four(tmp_path_factory):
    return four_cylinder_file(str(tmp_path_factory.mktemp("partial4")))


@functools.cache
def sim_blocks(engine_key, channels, seed, drift=0.1, cycles=12, speed_rpm=1200.0, load_nm=20.0):
    engine = {"4": ENGINE4, "3": ENGINE3}[engine_key]
    tb = SimTestBed(config=sim_config(engine, channels, drift=drift), speed_rpm=speed_rpm, load_nm=load_nm,
                    cycles=cycles, seed=seed)
    return tuple(tb.blocks()), tb.metadata()


def derived(blocks, metadata, **options):
    cfg = PipelineConfig.for_recording(RecordingInfo.from_metadata(metadata), kind="encoder", **options)
    return list(run(blocks, cfg)), cfg


def truth_cycles(blocks):
    return {(b.cycle, b.cylinder): b for b in blocks if isinstance(b, B.TruthCycle)}


def truth_pressure(blocks):
    tp = [b for b in blocks if isinstance(b, B.TruthPressure)]
    return tp[0].theta0_deg, np.concatenate([b.pressure_bar for b in tp]).astype(np.float64)


# ---- an independent NumPy computation from the raw samples -----------------------------------
def slider_crank_volume_m3(theta_local_deg, bore_m, stroke_m, conrod_m, compression_ratio):
    th = np.radians(theta_local_deg)
    r = 0.5 * stroke_m
    area = 0.25 * np.pi * bore_m**2
    x = r * (1.0 - np.cos(th)) + conrod_m - np.sqrt(conrod_m**2 - (r * np.sin(th)) ** 2)
    return area * stroke_m / (compression_ratio - 1.0) + area * x


def numpy_imep_cyl1(raw_path, n_poly=POLY_N, window=(-100.0, -30.0)):
    """Net IMEP (bar) of cylinder 1 per cycle, from the raw counter ticks and ADC codes of
    ``raw_path``: unwrap the 32-bit edge times, nominal 1 deg marks counted from the index,
    sample angles by linear interpolation, pegging by the polytropic least squares, trapezoidal
    p dV. Returns {cycle: imep}."""
    rec = open_recording(raw_path)
    meta = rec.metadata
    eng = meta["engine"]

    def edge_ticks(topic):
        t = np.concatenate([b.ticks for b in rec.blocks(topic)]).astype(np.int64)
        return t

    rev, deg = edge_ticks("/raw/encoder/rev"), edge_ticks("/raw/encoder/deg")
    wrap = 2**32

    def since_trigger(t):
        return ((t[0] - rev[0]) % wrap) + np.concatenate([[0], np.cumsum(np.diff(t) % wrap)])

    tb_hz = meta["sensors"]["counters"]["timebase_hz"]
    rev_s, deg_s = since_trigger(rev) / tb_hz, since_trigger(deg) / tb_hz
    r = np.searchsorted(rev_s, deg_s, side="right") - 1
    mark = np.arange(deg_s.size) - np.searchsorted(deg_s, rev_s)[r]
    theta_edges = meta["trigger_angle_deg"] + 360.0 * r + mark
    adc = list(rec.blocks("/raw/adc"))
    ch = adc[0].channels[adc[0].channel_index("p_cyl1")]
    codes = np.concatenate([b.codes[:, adc[0].channel_index("p_cyl1")] for b in adc]).astype(np.float64)
    p_rel = (codes * ch.volts_per_code + ch.volts_offset) * ch.unit_per_volt + ch.unit_offset
    t_s = np.arange(codes.size) / adc[0].sample_rate_hz
    ok = (t_s >= deg_s[0]) & (t_s <= deg_s[-1])
    theta = np.interp(t_s[ok], deg_s, theta_edges)
    p_rel = p_rel[ok]
    geo = (eng["bore_m"], eng["stroke_m"], eng["conrod_m"], eng["compression_ratio"])
    local = np.round(np.arange(-360.0, 360.0 + 1e-9, 0.1), 10)
    vol = slider_crank_volume_m3(local, *geo)
    swept = 0.25 * np.pi * geo[0] ** 2 * geo[1]
    comp = (local >= window[0]) & (local <= window[1])
    out = {}
    for k in range(int(theta[0] // 720.0) + 1, int(theta[-1] // 720.0)):
        if 720.0 * k + 360.0 > theta[-1]:
            break
        p = np.interp(720.0 * k + local, theta, p_rel)
        slope, intercept = np.polyfit(vol[comp] ** -n_poly, p[comp], 1)
        p_abs = p - intercept  # pegged: p + dp = C V^-n with dp = -intercept
        out[k] = float(np.sum(0.5 * (p_abs[1:] + p_abs[:-1]) * np.diff(vol)) / swept)
    return out


# ---- acceptance: four cylinders, cylinder 1 indicated, no manifold ----------------------------
def test_four_cylinders_one_indicated_no_manifold(four):
    raw, out, summary = four
    assert summary.pressure["pegging"]["method"] == "polytropic"
    assert summary.pressure["indicated_cylinders"] == [1]
    rec = open_recording(out)
    prov = rec.metadata["provenance"]
    assert prov["pegging"] == {"method": "polytropic", "polytropic_n": POLY_N, "window_deg": [-100.0, -30.0]}
    assert prov["indicated_cylinders"] == [1]
    ms = [b for _, _, b in rec.iter_messages(["/derived/cycles"]) if isinstance(b, B.CycleMetrics)]
    assert ms and {m.cylinder for m in ms} == {1}  # the others absent, not NaN rows
    truth = {(b.cycle, b.cylinder): b for _, _, b in open_recording(raw).iter_messages(["/truth/cycles"])}
    ref = numpy_imep_cyl1(raw)
    assert len(ms) >= 10
    for m in ms:
        tr = truth[(m.cycle, 1)]
        assert abs(m.imep_net_bar / tr.imep_net_bar - 1.0) < 0.01  # measured 0.12 %
        assert abs(m.imep_net_bar / ref[m.cycle] - 1.0) < 0.01  # measured 0.06 %
        assert abs(m.pmax_bar / tr.pmax_bar - 1.0) < 0.005  # measured 0.16 % (n 1.32 for a gas of 1.34)
        assert abs(m.theta_pmax_deg - tr.theta_pmax_deg) < 0.2  # measured 0.04 deg
    # the engine cycle is the four-cylinder one, and the merged trace is cylinder 1's throughout
    cs = load_cycles(out)
    assert cs.cylinders == (1,) and cs.pressure_bar.shape[2] == 1
    assert cycle_start_deg(ENGINE4["firing_tdc_deg"]) == -90.0
    np.testing.assert_array_equal(cs.theta_deg[:, 0] - 720.0 * cs.cycles, -90.0)
    np.testing.assert_array_equal(cs.merged_bar, cs.pressure_bar[:, :, 0])
    assert cs.metrics["pmax_bar"].shape == (len(cs), 1) and not np.isnan(cs.metrics["pmax_bar"]).all()
    with pytest.raises(ValueError, match="every cylinder 1..4"):
        cs.synthesised_alpha_rad_s2()


def test_cli_pegging_option_and_errors(four, tmp_path, capsys):
    raw, _, _ = four
    assert main(["process", str(raw), "--pegging", "fixed", "-o", str(tmp_path / "f.mcap"), "-q"]) == 0
    printed = capsys.readouterr().out
    assert "cylinders indicated: 1 of 4; pegging: fixed 1 bar at intake BDC" in printed
    assert open_recording(tmp_path / "f.mcap").metadata["provenance"]["pegging"]["method"] == "fixed"
    assert main(["process", str(raw), "--pegging", "manifold", "-o", str(tmp_path / "m.mcap"), "-q"]) != 0
    err = capsys.readouterr().err
    assert "p_man" in err and "polytropic or fixed" in err and "Traceback" not in err
    assert not (tmp_path / "m.mcap").exists()


def test_channel_errors_name_the_channel():
    info = RecordingInfo.from_metadata({"engine": {"n_cylinders": 4, "firing_tdc_deg": [0, 540, 180, 360]}},
                                       analog_channels=["p_cyl1"])
    cfg = PipelineConfig.for_recording(info, kind="encoder")
    with pytest.raises(PressureChannelError, match="p_cyl5.*4 cylinders"):
        cfg.with_channels(["p_cyl1", "p_cyl5"])
    with pytest.raises(PressureChannelError, match="no cylinder pressure channel"):
        cfg.with_channels(["p_man"])
    with pytest.raises(ValueError, match="pegging method must be one of"):
        PipelineConfig(pegging_method="bdc")


# ---- two of three cylinders ------------------------------------------------------------------
def test_two_of_three_cylinders():
    blocks, meta = sim_blocks("3", ("p_cyl2", "p_cyl3"), seed=1)  # cylinder 1 (and p_man) not recorded
    out, cfg = derived(blocks, meta)
    assert cfg.cycles_config().cylinders == (2, 3) and cfg.cycles_config().pegging_method == "polytropic"
    assert cfg.pressure_config().channels == ("p_cyl2", "p_cyl3")
    truth = truth_cycles(blocks)
    ms = [b for b in out if isinstance(b, B.CycleMetrics)]
    assert {m.cylinder for m in ms} == {2, 3} and len(ms) >= 18
    for m in ms:
        tr = truth[(m.cycle, m.cylinder)]
        assert abs(m.imep_net_bar / tr.imep_net_bar - 1.0) < 0.01
        assert abs(m.pmax_bar / tr.pmax_bar - 1.0) < 0.005
        assert abs(m.theta_pmax_deg - tr.theta_pmax_deg) < 0.2
    th0, p_true = truth_pressure(blocks)
    cps = [b for b in out if isinstance(b, B.CylinderPressure)]
    assert cps and all(b.pressure_bar.shape[1] == 2 for b in cps)
    cs = cycle_set(out, {"provenance": {"indicated_cylinders": [2, 3]}, "engine": meta["engine"]})
    assert cs.cylinders == (2, 3) and cs.firing_tdc_deg == (240.0, 480.0)
    for i, k in enumerate(cs.cycles):
        idx = np.round(cs.theta_deg[i] - th0).astype(int)
        local = cs.theta_deg[i] - 720.0 * k
        # merged: the indicated cylinder whose firing TDC is nearest: 2 over 0..360 deg, else 3
        owner = np.where((local >= 0.0) & (local < 360.0), 2, 3)
        want = p_true[idx, owner - 1]
        assert np.abs(cs.merged_bar[i] - want).max() < 0.1
        for c in range(2):
            assert np.abs(cs.pressure_bar[i, :, c] - p_true[idx, c + 1]).max() < 0.1


# ---- pegging methods on a recording with drifting sensors and a manifold channel -------------
def _compression_bias(out, blocks, cylinders, window=(-100.0, -30.0)):
    """Mean (pegged - true) pressure over each cylinder's compression window, bar, per cycle."""
    th0, p_true = truth_pressure(blocks)
    tdc = {1: 0.0, 2: 240.0, 3: 480.0}
    bias = []
    for b in out:
        if not isinstance(b, B.CylinderPressure):
            continue
        th = b.theta0_deg + b.step_deg * np.arange(b.pressure_bar.shape[0])
        for col, c in enumerate(cylinders):
            local = np.mod(th - tdc[c] + 360.0, 720.0) - 360.0
            sel = (local >= window[0]) & (local <= window[1])
            idx = np.round(th[sel] - th0).astype(int)
            bias.append(float(np.mean(b.pressure_bar[sel, col] - p_true[idx, c - 1])))
    return np.array(bias)


@functools.cache
def methods_compared():
    """Every pegging method on one drifting (1 bar/s) recording that has p_man."""
    blocks, meta = sim_blocks("3", ("p_cyl1", "p_cyl2", "p_cyl3", "p_man"), seed=2, drift=1.0)
    truth = truth_cycles(blocks)
    p_man = meta["test_point"]["manifold_pressure_bar"]
    res = {}
    for name, opts in {"manifold": {"pegging_method": "manifold"},
                       "polytropic 1.32": {"pegging_method": "polytropic"},
                       "polytropic fitted": {"pegging_method": "polytropic", "polytropic_n": None},
                       "fixed": {"pegging_method": "fixed", "intake_bdc_bar": p_man}}.items():
        out, _ = derived(blocks, meta, **opts)
        ms = [b for b in out if isinstance(b, B.CycleMetrics)]
        pmax = np.array([m.pmax_bar / truth[(m.cycle, m.cylinder)].pmax_bar - 1.0 for m in ms])
        imep = np.array([m.imep_net_bar / truth[(m.cycle, m.cylinder)].imep_net_bar - 1.0 for m in ms])
        res[name] = (len(ms), _compression_bias(out, blocks, (1, 2, 3)), pmax, imep)
    return res


def test_polytropic_offset_against_truth_with_drifting_sensors():
    res = methods_compared()
    for name in ("polytropic 1.32", "polytropic fitted"):
        n, bias, pmax, imep = res[name]
        assert n >= 24
        # the fit removes the 1 bar/s drift (0.1 bar per cycle) to within a few hundredths
        assert np.abs(bias).max() < 0.04, (name, np.abs(bias).max())  # measured 0.023 fitted, 0.031 with 1.32
        assert np.abs(pmax).max() < 0.005 and np.abs(imep).max() < 0.01


def test_three_methods_compared_on_a_recording_with_manifold():
    res = methods_compared()
    counts = {name: r[0] for name, r in res.items()}
    assert min(counts.values()) >= 24
    for name, (_, bias, pmax, imep) in res.items():
        assert np.abs(bias).max() < 0.04, name  # every method pegs to within 0.04 bar here
        assert np.abs(pmax).max() < 0.005, name
        assert np.abs(imep).max() < 0.01, name
    # the fitted exponent is unbiased; 1.32 against a gas of 1.34 reads compression a little high
    assert abs(res["polytropic fitted"][1].mean()) < abs(res["polytropic 1.32"][1].mean())
    assert res["polytropic 1.32"][1].mean() > 0.0


def test_fixed_pegging_is_the_given_pressure_at_intake_bdc():
    blocks, meta = sim_blocks("4", ("p_cyl1",), seed=5, cycles=10)
    p_bdc = 0.9  # a value the recording does not know; the pegged trace must hold it at intake BDC
    out, cfg = derived(blocks, meta, pegging_method="fixed", intake_bdc_bar=p_bdc)
    assert cfg.cycles_config().pegging_method == "fixed" and cfg.pressure_config().manifold_channel is None
    cps = [b for b in out if isinstance(b, B.CylinderPressure)]
    assert cps
    p_man = meta["test_point"]["manifold_pressure_bar"]
    th0, p_true = truth_pressure(blocks)
    for b in cps:
        th = b.theta0_deg + np.arange(b.pressure_bar.shape[0])
        local = np.mod(th + 360.0, 720.0) - 360.0
        i = int(np.argmin(np.abs(local + 180.0)))
        assert abs(b.pressure_bar[i - 2:i + 3, 0].mean() - p_bdc) < 0.02
        # = the true trace shifted by p_bdc - p_man (the true pressure at BDC is p_man)
        idx = np.round(th - th0).astype(int)
        err = b.pressure_bar[:, 0] - p_true[idx, 0] - (p_bdc - p_man)
        assert np.abs(err).max() < 0.1


# ---- chunk-size invariance of the new cases --------------------------------------------------
@pytest.mark.parametrize("method", ["polytropic", "fixed"])
def test_chunk_size_invariance_partial_indication(method):
    blocks, meta = sim_blocks("4", ("p_cyl1",), seed=5, cycles=10)
    opts = {"pegging_method": method, "polytropic_n": None}
    a, _ = derived(blocks, meta, **opts)
    b, _ = derived(split_blocks(blocks, 11), meta, **opts)
    pick = (B.CylinderPressure, B.MergedPressure, B.CycleMetrics)
    def key(x):
        return (type(x).__name__, x.cycle, getattr(x, "cylinder", 0))

    a = sorted((x for x in a if isinstance(x, pick)), key=key)
    b = sorted((x for x in b if isinstance(x, pick)), key=key)
    assert len(a) == len(b) and len(a) > 10
    for x, y in zip(a, b):
        assert type(x) is type(y) and x.cycle == y.cycle
        if isinstance(x, B.CycleMetrics):
            assert (x.pmax_bar, x.imep_net_bar, x.theta_pmax_deg) == (y.pmax_bar, y.imep_net_bar, y.theta_pmax_deg)
        else:
            np.testing.assert_array_equal(x.pressure_bar, y.pressure_bar)


# ---- kernels against NumPy -------------------------------------------------------------------
def _compression_windows(rng, n_win=6, m=701, n_true=1.36):
    local = np.linspace(-100.0, -30.0, m)
    v_rel = np.stack([1.0 + 4.75 * (1.0 - np.cos(np.radians(local + rng.normal(0, 0.5)))) for _ in range(n_win)])
    dp = rng.uniform(-3.0, 3.0, n_win)
    c = rng.uniform(0.5, 1.5, n_win)
    p = c[:, None] * v_rel ** -n_true * 40.0 - dp[:, None] + rng.normal(0.0, 0.02, v_rel.shape)
    return p, v_rel, dp


def test_polytropic_kernel_matches_numpy_least_squares():
    rng = np.random.default_rng(7)
    p, v_rel, dp_true = _compression_windows(rng)
    m = p.shape[1]
    flat = np.concatenate([p.ravel(), [np.nan] * 5])
    ia = np.arange(p.shape[0]) * m
    ia = np.append(ia, [flat.size - 3, flat.size - m])  # outside, and a window holding NaN
    v_all = np.vstack([v_rel, v_rel[:2]])
    for n_fixed in (1.32, 0.0):
        out, n_out = np.empty(ia.size), np.empty(ia.size)
        _knot_polytropic(flat, ia, m, 0, flat.size, 0, v_all, n_fixed, N_FIT_RANGE[0], N_FIT_RANGE[1], out, n_out)
        assert np.isnan(out[-2:]).all() and np.isnan(n_out[-2:]).all()
        for i in range(p.shape[0]):
            if n_fixed:
                n_ref = n_fixed
            else:
                def ssr(n, i=i):
                    coef = np.polyfit(v_rel[i] ** -n, p[i], 1)
                    return float(np.sum((np.polyval(coef, v_rel[i] ** -n) - p[i]) ** 2))
                n_ref = scipy.optimize.minimize_scalar(ssr, bounds=N_FIT_RANGE, method="bounded",
                                                       options={"xatol": 1e-10}).x
                assert abs(n_out[i] - n_ref) < 1e-5
            _, intercept = np.polyfit(v_rel[i] ** -n_ref, p[i], 1)
            assert abs(out[i] - (-intercept)) < (1e-9 if n_fixed else 1e-4)
        if not n_fixed:  # the fitted exponent and offset recover the synthetic ones
            assert np.abs(n_out[:-2] - 1.36).max() < 0.01 and np.abs(out[:-2] - dp_true).max() < 0.05


def test_fixed_knot_kernel_matches_numpy():
    rng = np.random.default_rng(3)
    cyl = rng.normal(2.0, 0.5, 5000)
    step, half = 0.1, 2.5
    b = np.array([100.0, 250.3, 499.0, 10.0])  # the last too close to the start
    out = np.empty(b.size)
    _knot_fixed(cyl, b, half, step, 300, 5000, 0, 0.87, out)
    for i, bi in enumerate(b):
        ia, ib = int(np.rint((bi - half) / step)), int(np.rint((bi + half) / step)) + 1
        want = np.nan if ia < 300 or ib > 5000 else 0.87 - cyl[ia:ib].mean()
        np.testing.assert_allclose(out[i], want, rtol=0, atol=1e-12)


@pytest.mark.parametrize("tdc, expect_window", [((0.0, 540.0, 180.0, 360.0), 90.0), ((240.0, 480.0), None),
                                                ((0.0,), None)])
def test_merge_owner_is_the_nearest_indicated_firing_tdc(tdc, expect_window):
    theta = np.arange(-90.0, 630.0, 1.0) + 1440.0
    p_cyl = np.arange(theta.size * len(tdc), dtype=np.float64).reshape(theta.size, len(tdc))
    owner, p = np.empty(theta.size, np.int64), np.empty(theta.size)
    _merge_owner(theta, 1440.0, np.asarray(tdc), p_cyl, owner, p)
    local = np.mod(theta[:, None] - 1440.0 - np.asarray(tdc)[None, :] + 360.0, 720.0) - 360.0
    # nearest; of two equally near, the one before its TDC (local < 0)
    key = np.abs(local) * 4 + (local >= 0)
    np.testing.assert_array_equal(owner, np.argmin(key, axis=1))
    np.testing.assert_array_equal(p, p_cyl[np.arange(theta.size), owner])
    if expect_window:  # every cylinder indicated: each owns [-90, 90) around its firing TDC
        assert np.all(np.abs(local[np.arange(theta.size), owner]) <= expect_window)
        assert np.all(local[np.arange(theta.size), owner] < expect_window)


@pytest.mark.parametrize("tdc, start", [((0.0, 240.0, 480.0), -120.0), ((0.0, 540.0, 180.0, 360.0), -90.0),
                                        ((0.0, 360.0), -180.0), ((0.0,), -360.0)])
def test_cycle_window_holds_every_owner_window(tdc, start):
    assert cycle_start_deg(tdc) == start
    half = 360.0 / len(tdc)
    for t in tdc:  # each cylinder's [-w/2, w/2) around its firing TDC inside [start, start + 720)
        lo = start + np.mod(t - half - start, 720.0)
        assert lo + 2.0 * half <= start + 720.0 + 1e-9


def test_absolute_and_none_pegging_keep_the_trace_as_recorded():
    """No drift (three cylinders, 1800 rpm): "absolute" and "none" add nothing to the recorded
    trace, so the trace minus the truth is the simulated sensor's own constant offset in every
    cycle (no per-cycle estimate moves it), the two bit-identical; polytropic pegging moves it."""
    blocks, meta = sim_blocks("3", ("p_cyl1", "p_cyl2", "p_cyl3"), seed=8, drift=0.0, cycles=8, speed_rpm=1800.0)
    th0, p_true = truth_pressure(blocks)
    outs = {m: derived(blocks, meta, pegging_method=m)[0] for m in ("absolute", "none", "polytropic")}
    cps = {m: [b for b in out if isinstance(b, B.CylinderPressure)] for m, out in outs.items()}
    assert len(cps["absolute"]) >= 5
    shifts = {}
    for m, blocks_m in cps.items():
        means = []
        for b in blocks_m:
            th = b.theta0_deg + np.arange(b.pressure_bar.shape[0])
            idx = np.round(th - th0).astype(int)
            means.append(np.mean(b.pressure_bar - p_true[idx], axis=0))
        shifts[m] = np.array(means)
    assert np.ptp(shifts["absolute"], axis=0).max() < 0.005  # bar: constant over cycles (noise, gain error)
    assert np.abs(shifts["absolute"]).min() > 0.1  # the sensor's offset, kept
    assert all(np.array_equal(a.pressure_bar, b.pressure_bar) for a, b in zip(cps["absolute"], cps["none"]))
    assert np.abs(shifts["polytropic"]).max() < 0.05  # pegging removes it
