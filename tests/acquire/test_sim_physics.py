"""Physics of the simulated test bed: figures that would fail if a model were wrong."""

import math

import numpy as np
import pytest
import scipy.signal as ss

from crankpress.acquire.sim import sensors
from crankpress.acquire.sim.combustion import OperatingPointError, friction_torque_nm
from crankpress.acquire.sim.config import SimConfig, SimConfigError
from crankpress.acquire.sim.testbed import SimTestBed
from crankpress.recording.blocks import CounterKind

TB = 80e6


def _collect(tb):
    out = {}
    for b in tb.blocks():
        out.setdefault(type(b).__name__, []).append(b)
    return out


def _kin(rec):
    k = rec["TruthKinematics"]
    t = np.concatenate([b.t_s for b in k])
    om = np.concatenate([b.omega_rad_s for b in k])
    th = k[0].theta0_deg + np.arange(t.size) * 1.0
    return th, t, om


def _edges(rec, channel):
    blocks = [b for b in rec["CounterBlock"] if b.channel == channel]
    assert [b.first_edge for b in blocks] == list(
        np.cumsum([0] + [len(b) for b in blocks[:-1]]))
    return np.concatenate([b.ticks for b in blocks])


@pytest.fixture(scope="module")
def nominal():
    tb = SimTestBed(speed_rpm=1000.0, load_nm=10.0, cycles=80, seed=11)
    return tb, _collect(tb)


def _cycles(rec):
    tc = rec["TruthCycle"]
    return {f: np.array([getattr(b, f) for b in tc]) for f in
            ("pmax_bar", "theta_pmax_deg", "imep_net_bar", "imep_gross_bar", "heat_j")}


@pytest.mark.slow
def test_mean_speed_within_half_percent(nominal):
    tb, rec = nominal
    th, t, _ = _kin(rec)
    mean_rpm = (th[-1] - th[0]) / (t[-1] - t[0]) / 6.0
    assert abs(mean_rpm / 1000.0 - 1.0) < 0.005
    assert abs(mean_rpm / 1000.0 - 1.0) < 0.001  # aim: far better than the requirement


def test_pressure_figures_plausible(nominal):
    tb, rec = nominal
    c = _cycles(rec)
    assert len(rec["TruthCycle"]) >= 3 * 78
    assert 12.0 < c["pmax_bar"].mean() < 25.0
    assert 5.0 < c["theta_pmax_deg"].mean() < 25.0
    assert 2.0 < c["imep_net_bar"].mean() < 3.2
    cov_imep = 100 * c["imep_net_bar"].std() / c["imep_net_bar"].mean()
    cov_pmax = 100 * c["pmax_bar"].std() / c["pmax_bar"].mean()
    assert 1.0 <= cov_imep <= 5.0
    assert 5.0 <= cov_pmax <= 12.0
    assert 0.3 < tb.operating_point["manifold_pressure_bar"] < 0.5


def test_indicated_torque_balances_brake_plus_friction(nominal):
    tb, rec = nominal
    c = _cycles(rec)
    g = tb.geometry
    t_ind = c["imep_net_bar"].mean() * 1e5 * g.swept_volume_m3 * g.n_cylinders / (4 * math.pi)
    t_need = 10.0 + float(friction_torque_nm(g, tb.config.crank_train, 1000.0))
    assert abs(t_ind / t_need - 1.0) < 0.02


def test_higher_load_raises_pressure():
    lo = SimTestBed(speed_rpm=1000.0, load_nm=10.0, cycles=2).operating_point
    hi = SimTestBed(speed_rpm=1000.0, load_nm=20.0, cycles=2).operating_point
    assert hi["manifold_pressure_bar"] > lo["manifold_pressure_bar"] + 0.08
    with pytest.raises(OperatingPointError, match="manifold pressure"):
        SimTestBed(speed_rpm=1000.0, load_nm=200.0, cycles=2)


def test_truth_pressure_matches_cycle_truth_and_adc(nominal):
    tb, rec = nominal
    tp = rec["TruthPressure"]
    p = np.concatenate([b.pressure_bar for b in tp])
    theta = tp[0].theta0_deg + np.arange(p.shape[0])
    c1 = [b for b in rec["TruthCycle"] if b.cylinder == 1]
    for b in c1[:5]:
        j = int(np.searchsorted(theta, b.firing_tdc_deg))
        win = p[j - 60:j + 60, 0]
        assert abs(win.max() - b.pmax_bar) < 0.02 * b.pmax_bar
    # ADC channel 1 (relative, nominal calibration) follows the true pressure
    ab = rec["AnalogBlock"]
    v = np.concatenate([b.values("p_cyl1") for b in ab])
    assert ab[0].codes.dtype == np.int16 and ab[0].codes.shape[1] == 4
    _, t, _ = _kin(rec)
    assert v.size == int(math.floor(t[-1] * 1e5)) + 1  # samples up to the last angle
    ts = np.arange(v.size) / 1e5
    p_true = np.interp(ts, t, p[:, 0])
    resid = v - (p_true - p_true[0])
    assert np.std(resid - np.polyval(np.polyfit(ts, resid, 1), ts)) < 0.05
    pman = np.concatenate([b.values("p_man") for b in ab])
    assert abs(pman.mean() - tb.operating_point["manifold_pressure_bar"]) < 0.01


def _mode_peak_hz(cfg, rpm=1500.0, cycles=100):
    tb = SimTestBed(cfg, speed_rpm=rpm, load_nm=10.0, cycles=cycles, seed=3)
    _, t, om = _kin(_collect(tb))
    fs = 1000.0
    tu = np.arange(t[0], t[-1], 1.0 / fs)
    f, pxx = ss.welch(np.interp(tu, t, om), fs=fs, nperseg=4096, detrend="linear")
    orders = rpm / 60.0 * np.arange(0.5, 10.0, 0.5)
    ok = (f > 13.0) & (f < 24.0) & (np.min(np.abs(f[:, None] - orders), axis=1) > 0.6)
    i = int(np.argmax(np.where(ok, pxx, 0.0)))
    return f[i], pxx[i] / np.median(pxx[ok])


@pytest.mark.slow
def test_coupling_mode_visible_at_16p5_hz():
    f0, prominence = _mode_peak_hz(SimConfig())
    assert abs(f0 - 16.5) <= 1.0
    assert prominence > 3.0
    # a stiffer coupling moves the peak: the test sees the coupling, not an order line
    f1, _ = _mode_peak_hz(SimConfig().replace(coupling={"mode_hz": 21.0}), cycles=60)
    assert abs(f1 - 21.0) <= 1.0


def test_encoder_pattern_and_edge_times(nominal):
    tb, rec = nominal
    enc = rec["TruthEncoder"][0].mark_deg
    e = enc - np.arange(360)
    assert abs(e.sum()) < 1e-9 and 0.02 < np.sqrt(np.mean(e**2)) < 0.04
    assert e[0] > 0
    e2 = SimTestBed(cycles=2, seed=99).mark_deg
    np.testing.assert_array_equal(enc, e2)  # same encoder in every recording
    th, t, _ = _kin(rec)
    deg = sensors.unwrap_ticks(_edges(rec, "deg"))
    rev = sensors.unwrap_ticks(_edges(rec, "rev"))
    t_rev0 = 0.0
    n_rev = rev.size
    assert n_rev == 2 * 80 + 1
    assert deg.size == 360 * (n_rev - 1)
    # first fine edge comes after the trigger; ticks relative to the trigger
    d0 = (int(_edges(rec, "deg")[0]) - int(_edges(rec, "rev")[0])) % 2**32
    t_deg = (deg + d0) / TB
    ang = tb.trigger_angle_deg + (np.arange(deg.size) // 360) * 360.0 + enc[np.arange(deg.size) % 360]
    t_pred = np.interp(ang, th, t)
    # 1 deg linear interpolation of time vs angle: error << one tick period at 1000 rpm
    assert np.max(np.abs(t_deg - t_pred)) < 2e-7
    assert t_rev0 == 0.0
    # the pattern repeats every revolution: period-domain per-mark deviation is periodic
    dt = np.diff(t_deg.reshape(-1, 360), axis=1)  # (revs, 359): mark k -> k+1
    mark = dt.mean(axis=0)
    assert np.corrcoef(np.diff(enc)[:359], mark)[0, 1] > 0.9


def test_counter_wrap_decodes_exactly():
    start = 2**32 - int(0.3 * TB)
    cfg = SimConfig().replace(counters={"start_ticks": start})
    tb = SimTestBed(cfg, cycles=6, seed=4, keep_edge_times=True)
    rec = _collect(tb)
    raw = _edges(rec, "deg")
    assert raw.dtype == np.uint32
    assert np.any(np.diff(raw.astype(np.int64)) < 0)  # the counter wrapped
    blk = rec["CounterBlock"][0]
    assert blk.kind == CounterKind.EDGE_TIMESTAMP and blk.bits == 32
    assert int(_edges(rec, "rev")[0]) == start
    # decoded ticks of the rev channel equal floor(t * 80 MHz) of the true edge times
    th, t, _ = _kin(rec)
    rev = sensors.unwrap_ticks(_edges(rec, "rev"))
    t_true = tb.truth_edge_times_s("rev")
    np.testing.assert_array_equal(rev, np.floor(t_true * TB).astype(np.int64))
    np.testing.assert_allclose(t_true, np.interp(360.0 * np.arange(rev.size) +
                                                 tb.trigger_angle_deg, th, t), atol=1e-12)


def test_coast_down_rig():
    tb = SimTestBed(mode="coast_down", seed=2)
    rec = _collect(tb)
    assert "AnalogBlock" not in rec
    sp = rec["Setpoint"][0]
    assert sp.mode == "coast_down" and sp.load_nm == 0.0
    _, t, om = _kin(rec)
    assert abs(om[0] * 30 / math.pi - 600.0) < 1.0
    n_rev = sensors.unwrap_ticks(_edges(rec, "rev")).size
    n_deg = _edges(rec, "deg").size
    assert 10 <= n_rev <= 20 and 10 * 360 <= n_deg <= 20 * 360
    assert np.all(np.diff(om) <= 0)


def test_same_seed_same_blocks_different_seed_differs():
    def arrays(seed):
        out = []
        for b in SimTestBed(cycles=4, seed=seed, block_s=0.05).blocks():
            for name in ("ticks", "codes", "t_s", "omega_rad_s", "pressure_bar", "mark_deg"):
                if hasattr(b, name):
                    out.append(getattr(b, name))
            out.append(np.array([b.time_s]))
        return out

    a, b, c = arrays(5), arrays(5), arrays(6)
    assert len(a) == len(b)
    for x, y in zip(a, b):
        assert x.dtype == y.dtype and x.tobytes() == y.tobytes()
    assert len(a) != len(c) or any(x.tobytes() != y.tobytes() for x, y in zip(a, c))


def test_config_roundtrip_and_unknown_key(tmp_path):
    cfg = SimConfig().replace(combustion={"soc_mean_deg": -18.0})
    p = tmp_path / "sim.toml"
    p.write_text(cfg.to_toml())
    assert SimConfig.from_toml(p) == cfg
    p.write_text("[combustion]\nsoc_mean_degs = -18\n")
    with pytest.raises(SimConfigError, match="combustion.soc_mean_degs"):
        SimConfig.from_toml(p)


def test_metadata_json_able(nominal):
    import json

    tb, _ = nominal
    md = json.loads(json.dumps(tb.metadata()))
    assert md["trigger_angle_deg"] in (0.0, 360.0)
    assert len(md["sensors"]["adc"]["channels"]) == 4
    assert md["simulator"]["coupling"]["mode_hz"] == 16.5


def test_documented_defaults_are_current():
    """docs/simulator.md shows the defaults the code really uses."""
    import re
    from pathlib import Path

    from crankpress.acquire.sim.config import SimConfig

    doc = (Path(__file__).resolve().parents[2] / "docs" / "simulator.md").read_text()
    block = re.search(r"```toml\n(.*?)```", doc, re.S).group(1)
    assert block == SimConfig().to_toml()


@pytest.mark.parametrize("index_deg", [-37.5, 0.7, 123.0])
def test_index_angle_mounts_the_encoder_off_tdc(index_deg):
    """The index edge lies index_angle_deg after the firing TDC of cylinder 1 (truth frame),
    the marks keep their place relative to it, and the trigger is the index edge."""
    cfg = SimConfig().replace(encoder={"index_angle_deg": index_deg})
    tb = SimTestBed(cfg, cycles=3, seed=4, keep_edge_times=True)
    md = tb.metadata()
    assert md["sensors"]["encoder"]["index_angle_deg"] == index_deg
    assert (md["trigger_angle_deg"] - index_deg) in (0.0, 360.0)
    rec = _collect(tb)
    th, t, _ = _kin(rec)
    # angle of each edge from the 1 deg truth grid (linear in time: < 1e-3 deg), away from its ends
    ang_rev = np.interp(tb.truth_edge_times_s("rev"), t, th)
    want = md["trigger_angle_deg"] + 360.0 * np.arange(ang_rev.size)
    np.testing.assert_allclose(ang_rev[1:-1], want[1:-1], atol=1e-3)
    ang_deg = np.interp(tb.truth_edge_times_s("deg"), t, th)
    k = np.arange(ang_deg.size)
    want = md["trigger_angle_deg"] + 360.0 * (k // 360) + tb.mark_deg[k % 360]
    np.testing.assert_allclose(ang_deg[5:-5], want[5:-5], atol=1e-3)
    with pytest.raises(SimConfigError, match="index_angle_deg"):
        SimConfig().replace(encoder={"index_angle_deg": 400.0})
