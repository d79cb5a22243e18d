"""Real crank wheels: the simulated tooth pickup, automatic thresholds, wheel detection and
the synchronisation's tolerance beside the gap.

The pickup signals carry an attenuated (or split) tooth before the gap that moves from
revolution to revolution (gap ratios 2.5-5), DC offset, noise and amplitude drift; they are
imported without thresholds or tooth counts and checked against the simulator's truth.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from crankpress.acquire.import_map import build_blocks, load_map
from crankpress.acquire.sampled_edges import AutoEdgeState, extract_edges_auto
from crankpress.acquire.sim.config import SimConfig
from crankpress.acquire.sim.pickup import PickupConfig, adc_codes, pickup_from_truth, pickup_signal, ramp_kinematics
from crankpress.acquire.sim.testbed import SimTestBed
from crankpress.cli import main
from crankpress.process.kinematics import kinematics_flush, kinematics_step
from crankpress.process.teeth import teeth_init, teeth_step, tooth_kinematics_init
from crankpress.recording.blocks import TruthKinematics
from crankpress.recording.reader import open_recording

FS = 100e3
TIMER_HZ = 80e6
CFG = SimConfig().replace(engine={"bore_m": 0.0719, "stroke_m": 0.082, "conrod_m": 0.1375,
                                  "compression_ratio": 10.5},
                          crank_train={"j0_kg_m2": 0.09}, encoder={"index_angle_deg": 0.8})
PICKUP = PickupConfig(attenuation=0.45, gap_ratio_range=(2.5, 5.0), offset_v=0.3, noise_v=0.01,
                      drift_rel=0.1, first_tooth_deg=81.0, seed=5)


# ---- helpers --------------------------------------------------------------------------
def truth_arrays(blocks):
    tk = [b for b in blocks if isinstance(b, TruthKinematics)]
    return (np.concatenate([b.theta0_deg + b.step_deg * np.arange(len(b)) for b in tk]),
            np.concatenate([b.t_s for b in tk]), np.concatenate([b.omega_rad_s for b in tk]))


def import_blocks(sig, mapping_text, tmp_path):
    """:func:`build_blocks` on the signal as a mapped float channel (the CSV/TDMS reader's job)."""
    m = tmp_path / "wheel.toml"
    m.write_text(mapping_text)
    return build_blocks(load_map(m), lambda where, table: (sig.volts, {}, sig.sample_rate_hz))


def revolutions(blocks, rng=None):
    """Tooth blocks -> revolutions (optionally re-split at random sizes)."""
    if rng is not None:
        t = np.concatenate([b.ticks for b in blocks])
        g = np.concatenate([b.gap for b in blocks])
        b0, out, a = blocks[0], [], 0
        while a < t.size:
            b = min(t.size, a + int(rng.integers(1, 200)))
            out.append(type(b0)(b0.channel, b0.timer_hz, b0.bits, a, t[a:b], g[a:b], b0.teeth, b0.missing,
                                0.0))
            a = b
        blocks = out
    st, outs = teeth_init(blocks[0].teeth, blocks[0].missing), []
    for b in blocks:
        st, r = teeth_step(st, b)
        if len(r):
            outs.append(r)
    return st, outs


def cat(outs, name):
    return np.concatenate([getattr(r, name) for r in outs])


def speed_error(outs, blocks, sig, t_truth, w_truth):
    """RMS of the tooth kinematics' filtered speed minus the truth at the grid times, rad/s,
    away from the segment ends (the filters' start-up)."""
    ks = tooth_kinematics_init(None, teeth=blocks[0].teeth, missing=blocks[0].missing, timer_hz=TIMER_HZ,
                               skip_beside_gap=True)
    pieces = []
    for r in outs:
        ks, o = kinematics_step(ks, r)
        pieces += o
    pieces += kinematics_flush(ks)[1]
    err = []
    for seg in {p.segment for p in pieces}:
        t = np.concatenate([p.t_s for p in pieces if p.segment == seg])
        w = np.concatenate([p.omega_rad_s for p in pieces if p.segment == seg])
        tg = t + sig.t0_s + blocks[0].time_s  # ticks count from the first edge, edges from the first sample
        e = (w - np.interp(tg, t_truth, w_truth))[30:-30]
        err.append(e)
    e = np.concatenate(err)
    return float(np.sqrt(np.mean(e**2)))


def edge_error_s(blocks, sig):
    """Imported tooth times minus the true tooth centres: (full teeth RMS, tooth beside the gap RMS), s."""
    t = np.concatenate([b.ticks for b in blocks]).astype(np.int64) / TIMER_HZ
    truth = sig.tooth_t_s - sig.t0_s
    j = np.clip(np.searchsorted(truth, t), 1, truth.size - 1)
    j = np.where(np.abs(truth[j] - t) < np.abs(truth[j - 1] - t), j, j - 1)
    e = t - truth[j]
    beside = sig.position[j] == (blocks[0].teeth - blocks[0].missing - 1)
    return float(np.sqrt(np.mean(e[~beside] ** 2))), float(np.sqrt(np.mean(e[beside] ** 2)))


@pytest.fixture(scope="module")
def bed():
    """Blocks of the non-default engine at 1500 rpm, 16 cycles."""
    return list(SimTestBed(CFG, speed_rpm=1500, load_nm=12, cycles=16, seed=3).blocks())


# ---- the pickup model -----------------------------------------------------------------
def test_pickup_against_closed_form_reference():
    """Constant speed: the signal equals a direct sum over every tooth with the closed-form
    angle, the falling zero crossings lie on the tooth centres, and the gap ratio of each
    revolution is the drawn one."""
    rpm = 1800.0
    th, t, om = ramp_kinematics(rpm, rpm, 0.2, theta0_deg=-20.0)
    cfg = PickupConfig(noise_v=0.0, drift_rel=0.0, offset_v=0.0, first_tooth_deg=3.0, seed=1)
    sig = pickup_signal(th, t, om, cfg, FS)
    ts = sig.t_s
    ang = -20.0 + rpm * 6.0 * ts
    pitch, s = 6.0, cfg.width * 6.0
    ref = np.zeros(ts.size)
    rev0 = (math.floor((th[0] - 3.0) / pitch) - 2) // 60  # first revolution of the drawn gap ratios
    for k in range(-6, int(ang[-1] / pitch) + 3):
        pos, rev = k % 60, k // 60
        if pos >= 58:
            continue
        height, shift = 1.0, 0.0
        if pos == 57:
            r = sig.gap_ratio[rev - rev0]
            height, shift = cfg.attenuation, (r - 3.0) / (r + 1.0)
        u = ang - (3.0 + pitch * (k - shift))
        ref += -height * (u / s) * math.sqrt(math.e) * np.exp(-0.5 * (u / s) ** 2)
    ref *= cfg.amplitude_v * rpm / cfg.reference_rpm
    np.testing.assert_allclose(sig.volts, ref, rtol=0, atol=1e-6 * cfg.amplitude_v)
    # the signal crosses zero (falling) at every tooth centre
    v = np.interp(sig.tooth_t_s, ts, sig.volts)
    slope = cfg.amplitude_v * rpm / cfg.reference_rpm / (s / (rpm * 6.0)) * math.sqrt(math.e)
    assert np.max(np.abs(v)) < 5e-3 * slope / FS
    # gap ratio (gap / previous period) of each complete revolution = the drawn one
    pos, tt = sig.position, sig.tooth_t_s
    i0 = np.flatnonzero((pos == 0) & (np.arange(pos.size) >= 2))
    ratio = (tt[i0] - tt[i0 - 1]) / (tt[i0 - 1] - tt[i0 - 2])
    assert ratio.min() >= 2.5 - 1e-9 and ratio.max() <= 5.0 + 1e-9 and ratio.size >= 4
    assert np.ptp(ratio) > 0.3  # it varies from revolution to revolution


# ---- automatic thresholds: kernel against plain Python, chunk invariance ----------------
def reference_auto_edges(x, fs, seg, level_frac, hyst):
    """Plain-Python statement of the rule: running range over the current and the previous
    segment of ``seg`` samples, hysteresis around ``min + level_frac * range``."""
    out, armed, pending = [], False, None
    cur, prev_seg, n_in = [], None, 0
    for i, v in enumerate(x):
        cur.append(v)
        n_in += 1
        if prev_seg is not None:
            hi = max(max(cur), prev_seg[0])
            lo = min(min(cur), prev_seg[1])
            level = lo + level_frac * (hi - lo)
            low, high = level - hyst * (hi - lo), level + hyst * (hi - lo)
            if armed:
                if v < level:
                    pending = None
                elif pending is None and i > 0 and x[i - 1] < level:
                    pending = i - 1 + (level - x[i - 1]) / (v - x[i - 1])
                if v >= high and pending is not None:
                    out.append(pending)
                    armed, pending = False, None
            elif v <= low:
                armed = True
        if n_in >= seg:
            prev_seg, cur, n_in = (max(cur), min(cur)), [], 0
    return np.array(out) / fs


def test_auto_threshold_kernel_matches_reference_and_chunks():
    th, t, om = ramp_kinematics(2500.0, 900.0, 0.12)
    sig = pickup_signal(th, t, om, PickupConfig(teeth=36, missing=1, noise_v=0.03, seed=4), 50e3)
    x = sig.volts
    whole = extract_edges_auto(x, 50e3, window_s=0.01)
    np.testing.assert_allclose(whole, reference_auto_edges(x, 50e3, 500, 0.5, 0.1), rtol=0, atol=1e-15)
    falling = extract_edges_auto(x, 50e3, window_s=0.01, falling=True, level_fraction=0.4)
    np.testing.assert_allclose(falling, reference_auto_edges(-x, 50e3, 500, 0.6, 0.1), rtol=0, atol=1e-15)
    state, parts = AutoEdgeState(), []
    for a, b in [(0, 1), (1, 499), (499, 501), (501, 2777), (2777, x.size)]:
        parts.append(extract_edges_auto(x[a:b], 50e3, window_s=0.01, falling=True, level_fraction=0.4,
                                        state=state))
    np.testing.assert_array_equal(np.concatenate(parts), falling)
    with pytest.raises(ValueError, match="hysteresis"):
        extract_edges_auto(x, 50e3, level_fraction=0.9, hysteresis=0.2)


# ---- acceptance: 60-2 pickup through a CSV file, no thresholds, no tooth counts ---------
@pytest.mark.slow
def _import_pickup_csv(tmp_path, name: str, t_s: np.ndarray, volts: np.ndarray):
    """``crankpress import`` of a scope's two-column CSV (time, falling-edge pickup volts), thresholds
    and wheel left to the import; the recording's path."""
    csv = tmp_path / f"{name}.csv"
    np.savetxt(csv, np.column_stack([t_s, volts]), delimiter=",", header="time_s,pickup_v", comments="",
               fmt=("%.8f", "%.6f"))
    m = tmp_path / "wheel.toml"
    m.write_text('[csv]\ntime_column = "time_s"\n\n[sampled.crank]\ncolumn = "pickup_v"\nfalling = true\n')
    out = tmp_path / f"{name}.mcap"
    assert main(["import", str(csv), "--map", str(m), "-o", str(out), "-q"]) == 0
    return out


def test_60_2_pickup_csv_import_without_thresholds_or_counts(bed, tmp_path):
    th, t, om = truth_arrays(bed)
    sig = pickup_from_truth(bed, PICKUP, FS)
    blocks = open_recording(_import_pickup_csv(tmp_path, "scope", sig.t_s - sig.t0_s, sig.volts)).blocks(
        "/raw/teeth/crank")
    assert (blocks[0].teeth, blocks[0].missing) == (60, 2)  # detected
    st, outs = revolutions(blocks)
    valid = cat(outs, "valid")
    assert valid.size >= 28 and valid.mean() >= 0.95, [r.reasons for r in outs]  # measured 29 / 29
    full_s, beside_s = edge_error_s(blocks, sig)
    w_deg_s = 1500 * 6.0
    assert full_s * w_deg_s < 0.01  # deg; measured 0.002 deg (0.4 us)
    assert beside_s * w_deg_s < 0.05  # the attenuated tooth: measured 0.004 deg
    rms = speed_error(outs, blocks, sig, t, om)
    assert rms < 0.1  # rad/s at 157 rad/s; measured 0.032


def test_a_capture_of_four_revolutions_keeps_its_first_window(bed, tmp_path):
    """A scope capture of 0.16 s (four revolutions at 1500 rpm, two cycles) that starts inside a
    revolution: the automatic thresholds of its first 0.05 s window come from that window's own
    samples, so its teeth are found (before, no edge was taken there: 1.25 of the 4 revolutions
    lost, too few left to detect the wheel, and the import refused the file). Every tooth from the
    first one on is found at its true time, the 60-2 wheel detected, every revolution kept."""
    sig = pickup_from_truth(bed, PICKUP, FS)
    i0 = int(round(0.3137 * FS))  # inside a revolution, well after the start of the run
    rows = slice(i0, i0 + int(round(0.16 * FS)))
    t = sig.t_s[rows] - sig.t_s[i0]
    blocks = open_recording(_import_pickup_csv(tmp_path, "short", t, sig.volts[rows])).blocks("/raw/teeth/crank")
    assert (blocks[0].teeth, blocks[0].missing) == (60, 2)  # detected
    edges = np.concatenate([b.ticks for b in blocks]).astype(np.int64) / TIMER_HZ
    tt = sig.tooth_t_s - sig.t_s[i0]
    inside = (tt > 0) & (tt < t[-1])
    truth, position = tt[inside], sig.position[inside]
    pitch_s = 1.0 / (1500 / 60 * 60)
    assert edges[0] < truth[0] + 0.1 * pitch_s  # the first tooth of the capture, not one 0.05 s in
    assert edges.size >= truth.size - 1  # (the last tooth may fall after the last zero crossing)
    j = np.abs(edges[:, None] - truth[None, :]).argmin(axis=1)
    beside = position[j] == 57  # the attenuated tooth before the gap, which moves
    err_deg = (edges - truth[j]) * 1500 * 6.0
    assert np.sqrt(np.mean(err_deg[~beside] ** 2)) < 0.01  # deg, as on the whole run
    st, outs = revolutions(blocks)
    valid = cat(outs, "valid")
    assert valid.size >= 3 and valid.all(), [r.reasons for r in outs]


def test_36_1_wheel_on_a_speed_ramp(tmp_path):
    """Inductive amplitude falls 3.75x from 3000 to 800 rpm; offset, noise, drift."""
    th, t, om = ramp_kinematics(3000.0, 800.0, 1.5, theta0_deg=-30.0)
    cfg = PickupConfig(teeth=36, missing=1, attenuation=0.4, gap_ratio_range=(1.7, 3.0), noise_v=0.02,
                       offset_v=-0.7, seed=2)
    sig = pickup_signal(th, t, om, cfg, FS)
    blocks = import_blocks(sig, '[sampled.crank]\ncolumn = "v"\nfalling = true\n', tmp_path)
    assert (blocks[0].teeth, blocks[0].missing) == (36, 1)
    st, outs = revolutions(blocks)
    valid = cat(outs, "valid")
    assert valid.size >= 40 and valid.mean() >= 0.95, [r.reasons for r in outs]
    assert speed_error(outs, blocks, sig, t, om) < 0.2  # rad/s, 84-314 rad/s; measured 0.09


# ---- the tooth beside the gap: missed, split ------------------------------------------
def test_missed_and_split_tooth_beside_the_gap(tmp_path):
    th, t, om = ramp_kinematics(1200.0, 1600.0, 1.2, theta0_deg=10.0)
    # 0.2 of full height: inside the hysteresis band, the tooth gives no edge most of the time
    weak = pickup_signal(th, t, om, PickupConfig(attenuation=0.2, seed=8), FS)
    blocks = import_blocks(weak, '[sampled.crank]\ncolumn = "v"\nfalling = true\n', tmp_path)
    assert (blocks[0].teeth, blocks[0].missing) == (60, 2)  # not 60-3
    st, outs = revolutions(blocks)
    valid = cat(outs, "valid")
    assert valid.mean() >= 0.95 and st.missed_beside_gap >= 10, (st.missed_beside_gap, valid.size)
    kept = cat(outs, "mark_ticks")[valid]
    assert np.sum(kept[:, 57] < 0) == st.missed_beside_gap  # kept without tooth 57, nothing invented
    assert np.all(kept[:, :57] >= 0)
    assert speed_error(outs, blocks, weak, t, om) < 0.1
    for seed in range(2):  # chunk-size invariance of the sync with kept revolutions
        st2, outs2 = revolutions(blocks, np.random.default_rng(seed))
        for name in ("index", "valid", "mark_ticks", "n_marks"):
            assert np.array_equal(cat(outs2, name), cat(outs, name)), name
        assert st2.missed_beside_gap == st.missed_beside_gap
    # an edge lost in mid-revolution (tooth 20) is still flagged, with the tooth named
    ticks = np.concatenate([b.ticks for b in blocks])
    gap = np.concatenate([b.gap for b in blocks])
    i0 = np.flatnonzero(gap)[3]
    drop = i0 + 20
    b0 = blocks[0]
    cut = [type(b0)("crank", b0.timer_hz, b0.bits, 0, np.delete(ticks, drop), np.delete(gap, drop), 60, 2, 0.0)]
    _, outs3 = revolutions(cut)
    reasons = dict(x for r in outs3 for x in r.reasons)
    assert len(reasons) == 1 and "into tooth 20 is 2.00x" in next(iter(reasons.values()))
    assert "an edge missed" in next(iter(reasons.values()))
    # a split tooth (two humps, two edges): merged at the import, the wheel stays 60-2
    split = pickup_signal(th, t, om, PickupConfig(attenuation=0.6, split=True, seed=8), FS)
    blocks = import_blocks(split, '[sampled.crank]\ncolumn = "v"\nfalling = true\n', tmp_path)
    assert (blocks[0].teeth, blocks[0].missing) == (60, 2)
    st, outs = revolutions(blocks)
    assert cat(outs, "valid").mean() >= 0.95
    assert speed_error(outs, blocks, split, t, om) < 0.1
    # without the merge, revolutions have an edge too many: flagged, pointing at the split tooth
    blocks = import_blocks(split, '[sampled.crank]\ncolumn = "v"\nfalling = true\nteeth = 60\nmissing = 2\n'
                           'merge_split_teeth = false\n', tmp_path)
    st, outs = revolutions(blocks)
    assert cat(outs, "valid").mean() < 0.5
    text = [x[1] for r in outs for x in r.reasons]
    assert text and all("split" in x and "tooth" in x for x in text), text  # the reasons point at it


# ---- the mapping disagrees with the data ----------------------------------------------
def test_mapping_that_disagrees_with_the_wheel(tmp_path, capsys):
    th, t, om = ramp_kinematics(1500.0, 1500.0, 0.5)
    sig = pickup_signal(th, t, om, PICKUP, 40e3)
    csv = tmp_path / "scope.csv"
    np.savetxt(csv, np.column_stack([sig.t_s, sig.volts]), delimiter=",", header="time_s,pickup_v",
               comments="", fmt=("%.8f", "%.6f"))
    m = tmp_path / "wheel.toml"
    base = '[csv]\ntime_column = "time_s"\n\n[sampled.crank]\ncolumn = "pickup_v"\nfalling = true\n'
    m.write_text(base + "teeth = 36\nmissing = 1\n")
    assert main(["import", str(csv), "--map", str(m), "-o", str(tmp_path / "x.mcap"), "-q"]) == 2
    err = capsys.readouterr().err
    assert "sampled.crank" in err and "58 edges per revolution with a gap of" in err
    assert "the mapping says 36-1" in err and "teeth = 60 and missing = 2" in err
    m.write_text(base + "low = -0.5\n")
    assert main(["import", str(csv), "--map", str(m), "-o", str(tmp_path / "x.mcap"), "-q"]) == 2
    assert "give both low and high, or neither" in capsys.readouterr().err
    m.write_text(base + "auto_level = 0.5\nauto_hysteresis = 0.6\n")
    assert main(["import", str(csv), "--map", str(m), "-o", str(tmp_path / "x.mcap"), "-q"]) == 2
    assert "auto_hysteresis" in capsys.readouterr().err


def test_hall_pickup_as_int16_tdms_channel(tmp_path):
    """A Hall pickup (amplitude independent of speed) logged as raw int16 ADC codes in TDMS:
    the automatic thresholds work on codes as on volts; rising edges."""
    nptdms = pytest.importorskip("nptdms")
    th, t, om = ramp_kinematics(900.0, 2400.0, 0.8)
    cfg = PickupConfig(kind="hall", attenuation=0.7, amplitude_v=4.0, offset_v=0.5, noise_v=0.02, seed=9)
    sig = pickup_signal(th, t, om, cfg, 50e3)
    codes, _ = adc_codes(sig.volts)
    path = tmp_path / "wheel.tdms"
    with nptdms.TdmsWriter(str(path)) as w:
        w.write_segment([nptdms.ChannelObject("ADC", "Hall", codes, {"wf_increment": 1.0 / 50e3})])
    m = tmp_path / "wheel.toml"
    m.write_text('[sampled.crank]\ngroup = "ADC"\nchannel = "Hall"\n')
    out = tmp_path / "wheel.mcap"
    assert main(["import", str(path), "--map", str(m), "-o", str(out), "-q"]) == 0
    blocks = open_recording(out).blocks("/raw/teeth/crank")
    assert (blocks[0].teeth, blocks[0].missing) == (60, 2)
    st, outs = revolutions(blocks)
    valid = cat(outs, "valid")
    assert valid.size >= 15 and valid.mean() >= 0.95
    # a Hall edge is timed on the flank (mid-height), a fixed angle before the tooth centre
    # for full teeth: the speed is unaffected
    assert speed_error(outs, blocks, sig, t, om) < 0.2
