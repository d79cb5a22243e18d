"""Your own engine, your own data: the acceptance cases of issue 15, end to end through the CLI.

Each case is a recording of an engine the simulator was not built for, exported the way a
test bed or a scope would export it (TDMS with DAQmx scaling, a tab-separated text export,
a CSV bench export), imported with a mapping that carries the engine description, and
processed; the figures are compared with the simulator's truth or with an independent NumPy
computation from the exported samples.
"""

from __future__ import annotations

import numpy as np
import pytest

from crankpress.acquire.capture import record
from crankpress.acquire.sim.config import SimConfig
from crankpress.acquire.sim.pickup import PickupConfig, pickup_from_truth
from crankpress.acquire.sim.testbed import SimTestBed
from crankpress.cli import main
from crankpress.recording import blocks as B
from crankpress.recording.reader import open_recording

nptdms = pytest.importorskip("nptdms")

TB_HZ = 80e6


def _cat(blocks, field):
    return np.concatenate([getattr(b, field) for b in blocks])


def _metrics(path):
    return [b for b in open_recording(path).blocks("/derived/cycles") if isinstance(b, B.CycleMetrics)]


def _match(metrics, truth, t_shift_s=0.0, tol_s=2e-3):
    """(metric, truth) pairs of the same cylinder and firing TDC time (truth time - shift)."""
    pairs = []
    for m in metrics:
        cands = [t for t in truth if t.cylinder == m.cylinder and abs(t.time_s - t_shift_s - m.time_s) < tol_s]
        if cands:
            pairs.append((m, cands[0]))
    return pairs


def _engine_table(bore_mm, stroke_mm, conrod_mm, cr, cylinders, tdc_offset_deg, firing_order=None, extra=""):
    order = f"firing_order = {list(firing_order)}\n" if firing_order else ""
    return (f"[engine]\nbore_mm = {bore_mm}\nstroke_mm = {stroke_mm}\nconrod_mm = {conrod_mm}\n"
            f"compression_ratio = {cr}\ncylinders = {cylinders}\n{order}tdc_offset_deg = {tdc_offset_deg}\n{extra}")


# ---- 1. a foreign three-cylinder engine in a TDMS file with DAQmx scaling -------------------------
ENGINE = {"bore_m": 0.0719, "stroke_m": 0.082, "conrod_m": 0.1375, "compression_ratio": 10.0}
INDEX_DEG = 1.35  # the index edge lies 1.35 deg after the firing TDC of cylinder 1
START_TICKS = 2**32 - 2_400_000  # the free-running counters wrap 30 ms into the record
T0_S = 0.0437  # the start trigger (ADC sample 0) comes 43.7 ms after the counters' first edges
NAMES = {"p_cyl1": "Cylinder 1", "p_cyl2": "Cylinder 2", "p_cyl3": "Cylinder 3", "p_man": "MAP"}


@pytest.fixture(scope="module")
def foreign_tdms(tmp_path_factory):
    """The simulated foreign engine as a test bed's TDMS file: free-running counters whose
    trains start before the trigger, int16 ADC codes carrying a DAQmx linear scale."""
    d = tmp_path_factory.mktemp("foreign")
    cfg = SimConfig().replace(engine=ENGINE, crank_train={"j0_kg_m2": 0.085, "reciprocating_mass_kg": 0.33},
                              encoder={"index_angle_deg": INDEX_DEG, "seed": 12},
                              counters={"start_ticks": START_TICKS, "jitter_ns": 20.0},
                              adc={"sample_rate_hz": 50e3})
    bed = SimTestBed(cfg, speed_rpm=1400, load_nm=16, cycles=16, seed=21)
    raw = d / "sim.mcap"
    record(bed, raw, progress=False)
    rec = open_recording(raw)
    truth = [b for b in rec.blocks("/truth/cycles")]
    adc = rec.blocks("/raw/adc")
    fs = adc[0].sample_rate_hz
    n0 = int(round(T0_S * fs))
    codes = _cat(adc, "codes")[n0:]
    objs = [nptdms.RootObject({"rig": "foreign bed"})]
    for role, name in (("rev", "index"), ("deg", "marks")):
        objs.append(nptdms.ChannelObject("Counters", name, _cat(rec.blocks(f"/raw/encoder/{role}"), "ticks"),
                                         {"timebase_hz": TB_HZ}))
    for j, ch in enumerate(adc[0].channels):
        # DAQmx: raw codes, the code -> volts scale as NI_Scale[0] (no volts_per_code property)
        props = {"wf_increment": 1.0 / fs, "unit_string": "V", "NI_Number_Of_Scales": np.int32(1),
                 "NI_Scale[0]_Scale_Type": "Linear", "NI_Scale[0]_Linear_Slope": ch.volts_per_code,
                 "NI_Scale[0]_Linear_Y_Intercept": ch.volts_offset}
        objs.append(nptdms.ChannelObject("ADC", NAMES[ch.name], np.ascontiguousarray(codes[:, j]), props))
    tdms = d / "foreign.tdms"
    with nptdms.TdmsWriter(str(tdms)) as w:
        w.write_segment(objs)
    trigger_ticks = (START_TICKS + n0 * int(round(TB_HZ / fs))) % 2**32  # counter value at ADC sample n0
    chans = adc[0].channels
    mapping = f"[counters]\ntrigger_ticks = {trigger_ticks}\n\n"
    mapping += '[counters.rev]\ngroup = "Counters"\nchannel = "index"\n\n'
    mapping += '[counters.deg]\ngroup = "Counters"\nchannel = "marks"\n\n'
    for ch in chans:
        mapping += (f'[analog.channels.{ch.name}]\ngroup = "ADC"\nchannel = "{NAMES[ch.name]}"\nunit = "bar"\n'
                    f"unit_per_volt = {ch.unit_per_volt!r}\nunit_offset = {ch.unit_offset!r}\n\n")
    return d, tdms, mapping, truth, n0 / fs


def test_foreign_engine_tdms_with_engine_table(foreign_tdms, capsys):
    d, tdms, mapping, truth, t0 = foreign_tdms
    engine = _engine_table(71.9, 82.0, 137.5, 10.0, 3, INDEX_DEG)
    (d / "with.toml").write_text(mapping + engine)
    assert main(["import", str(tdms), "--map", str(d / "with.toml"), "-o", str(d / "with.mcap"), "-q"]) == 0
    assert main(["process", str(d / "with.mcap"), "-o", str(d / "with_p.mcap"), "-q"]) == 0
    err = capsys.readouterr().err
    assert "no engine description" not in err
    pairs = _match(_metrics(d / "with_p.mcap"), truth, t0)
    assert len(pairs) >= 30 and {m.cylinder for m, _ in pairs} == {1, 2, 3}
    for c in (1, 2, 3):
        pc = [(m, t) for m, t in pairs if m.cylinder == c]
        imep = np.array([m.imep_net_bar / t.imep_net_bar - 1.0 for m, t in pc])
        pmax = np.array([m.pmax_bar / t.pmax_bar - 1.0 for m, t in pc])
        angle = np.array([m.theta_pmax_deg - t.theta_pmax_deg for m, t in pc])
        assert abs(imep.mean()) < 0.005, (c, imep.mean())  # net IMEP within 0.5 %
        assert abs(angle.mean()) < 0.1, (c, angle.mean())  # angle of Pmax bias within 0.1 deg
        assert abs(pmax.mean()) < 0.002, (c, pmax.mean())  # Pmax within 0.2 %

    # the same file without the engine description: a warning naming the defaults, and wrong figures
    (d / "without.toml").write_text(mapping)
    assert main(["import", str(tdms), "--map", str(d / "without.toml"), "-o", str(d / "without.mcap"), "-q"]) == 0
    capsys.readouterr()
    assert main(["process", str(d / "without.mcap"), "-o", str(d / "without_p.mcap"), "-q"]) == 0
    assert "no engine description" in capsys.readouterr().err
    pairs = _match(_metrics(d / "without_p.mcap"), truth, t0)
    angle = np.mean([m.theta_pmax_deg - t.theta_pmax_deg for m, t in pairs])
    assert abs(angle + INDEX_DEG) < 0.15  # the index taken as TDC: every angle off by the offset


# ---- 2. a single-cylinder 60-2 engine, tab-separated scope export -------------------------------
def test_single_cylinder_60_2_text_export_without_thresholds(tmp_path):
    fs = 50e3
    cfg = SimConfig().replace(engine={"bore_m": 0.084, "stroke_m": 0.09, "conrod_m": 0.152,
                                      "compression_ratio": 11.0, "n_cylinders": 1, "firing_tdc_deg": (0.0,)},
                              crank_train={"j0_kg_m2": 0.16}, adc={"channels": ("p_cyl1",), "sample_rate_hz": fs})
    bed = SimTestBed(cfg, speed_rpm=1500, load_nm=5, cycles=26, seed=4)
    blocks = list(bed.blocks())
    wheel = PickupConfig(attenuation=0.45, gap_ratio_range=(2.5, 5.0), offset_v=0.25, noise_v=0.01,
                         drift_rel=0.1, first_tooth_deg=83.0, seed=9)
    sig = pickup_from_truth(blocks, wheel, fs)
    adc = [b for b in blocks if isinstance(b, B.AnalogBlock)]
    ch = adc[0].channels[0]
    volts = _cat(adc, "codes")[:, 0] * ch.volts_per_code + ch.volts_offset
    j0 = int(round(sig.t0_s * fs))
    n = min(sig.volts.size, volts.size - j0)
    rows = np.column_stack([(j0 + np.arange(n)) / fs, sig.volts[:n], volts[j0:j0 + n]])
    txt = tmp_path / "scope.txt"
    with open(txt, "w") as f:
        f.write("Time [s]\tPickup [V]\tPressure [V]\n")
        np.savetxt(f, rows, delimiter="\t", fmt=("%.7f", "%.5f", "%.6f"))
    (tmp_path / "scope.toml").write_text(
        '[csv]\ntime_column = "Time [s]"\n\n[sampled.crank]\ncolumn = "Pickup [V]"\nfalling = true\n\n'
        f'[analog.channels.p_cyl1]\ncolumn = "Pressure [V]"\nunit = "bar"\nunit_per_volt = {ch.unit_per_volt}\n\n'
        + _engine_table(84.0, 90.0, 152.0, 11.0, 1, wheel.first_tooth_deg, firing_order=[1]))
    out, proc = tmp_path / "scope.mcap", tmp_path / "scope_p.mcap"
    assert main(["import", str(txt), "--map", str(tmp_path / "scope.toml"), "-o", str(out), "-q"]) == 0
    teeth = open_recording(out).blocks("/raw/teeth/crank")
    assert (teeth[0].teeth, teeth[0].missing) == (60, 2)  # detected from the data
    assert main(["process", str(out), "-o", str(proc), "-q"]) == 0
    rec = open_recording(proc)
    excluded = [b for b in rec.blocks("/events") if getattr(b, "kind", "") == "excluded_revolution"] \
        if "/events" in {t.topic for t in rec.topics()} else []
    n_revs = int(round((sig.t_s[-1] - sig.t_s[0]) * 1500 / 60))
    assert len(excluded) <= 0.05 * n_revs, [b.detail for b in excluded]
    truth = [b for b in blocks if isinstance(b, B.TruthCycle)]
    pairs = _match(_metrics(proc), truth)
    assert len(pairs) >= 20  # the pressure processed into cycles
    pmax = np.array([m.pmax_bar / t.pmax_bar - 1.0 for m, t in pairs])
    angle = np.array([m.theta_pmax_deg - t.theta_pmax_deg for m, t in pairs])
    imep = np.array([m.imep_net_bar / t.imep_net_bar - 1.0 for m, t in pairs])
    assert abs(pmax.mean()) < 0.01 and abs(angle.mean()) < 0.3 and abs(imep.mean()) < 0.03, \
        (pmax.mean(), angle.mean(), imep.mean())


# ---- 3. a four-cylinder bench CSV: sampled 360 ppr track, TDC pulse, cylinder 1 only ------------
def _square(t, rising, width_s, tau_s):
    """A 0-5 V pulse train rising at ``rising`` (s), ``width_s`` long, with edges of time constant ``tau_s``."""
    k = np.clip(np.searchsorted(rising, t) - 1, 0, rising.size - 1)
    v = np.zeros_like(t)
    t = np.asarray(t)
    for kk in (k, np.minimum(k + 1, rising.size - 1)):
        r = rising[kk]
        up = np.clip((t - r) / tau_s, -50.0, 50.0)
        down = np.clip((t - r - width_s[kk]) / tau_s, -50.0, 50.0)
        v = np.maximum(v, 1.0 / (1.0 + np.exp(-up)) / (1.0 + np.exp(down)))
    return 5.0 * v


def _numpy_edges(t, v, level):
    """Rising crossings of ``level`` by linear interpolation (independent of crankpress)."""
    i = np.flatnonzero((v[:-1] < level) & (v[1:] >= level))
    return t[i] + (level - v[i]) / (v[i + 1] - v[i]) * (t[i + 1] - t[i])


def test_four_cylinder_bench_csv_cylinder_1_only(tmp_path):
    fs = 200e3
    engine4 = {"bore_m": 0.0805, "stroke_m": 0.0882, "conrod_m": 0.1436, "compression_ratio": 10.3,
               "n_cylinders": 4, "firing_tdc_deg": (0.0, 540.0, 180.0, 360.0)}  # firing order 1-3-4-2
    index_deg = -0.65
    cfg = SimConfig().replace(engine=engine4, crank_train={"j0_kg_m2": 0.14},
                              encoder={"index_angle_deg": index_deg},
                              adc={"channels": ("p_cyl1",), "sample_rate_hz": fs})
    bed = SimTestBed(cfg, speed_rpm=1300, load_nm=30, cycles=10, seed=6, keep_edge_times=True)
    blocks = list(bed.blocks())
    adc = [b for b in blocks if isinstance(b, B.AnalogBlock)]
    ch = adc[0].channels[0]
    p_volts = _cat(adc, "codes")[:, 0] * ch.volts_per_code + ch.volts_offset
    t = np.arange(p_volts.size) / fs
    rev, deg = bed.truth_edge_times_s("rev"), bed.truth_edge_times_s("deg")
    period = np.median(np.diff(deg))
    enc = _square(t, deg, np.full(deg.size, 0.5 * period), 0.6 / fs)
    tdc = _square(t, rev, np.full(rev.size, 3.0 * period), 0.6 / fs)
    rng = np.random.default_rng(1)
    enc += rng.normal(0, 0.05, t.size)
    tdc += rng.normal(0, 0.05, t.size)
    csv = tmp_path / "bench.csv"
    with open(csv, "w") as f:
        f.write("Time [s],Encoder A [V],TDC [V],Pressure [V]\n")
        np.savetxt(f, np.column_stack([t, enc, tdc, p_volts]), delimiter=",", fmt=("%.8f", "%.4f", "%.4f", "%.6f"))
    mapping = ('[csv]\ntime_column = "Time [s]"\n\n'
               '[sampled.rev]\nkind = "encoder"\ncolumn = "TDC [V]"\nlow = 1.0\nhigh = 4.0\n\n'
               '[sampled.deg]\nkind = "encoder"\ncolumn = "Encoder A [V]"\nlow = 1.0\nhigh = 4.0\n\n'
               f'[analog.channels.p_cyl1]\ncolumn = "Pressure [V]"\nunit = "bar"\n'
               f"unit_per_volt = {ch.unit_per_volt}\n\n"
               + _engine_table(80.5, 88.2, 143.6, 10.3, 4, index_deg, firing_order=[1, 3, 4, 2]))
    (tmp_path / "bench.toml").write_text(mapping)
    out, proc = tmp_path / "bench.mcap", tmp_path / "bench_p.mcap"
    assert main(["import", str(csv), "--map", str(tmp_path / "bench.toml"), "-o", str(out), "-q"]) == 0
    assert main(["process", str(out), "-o", str(proc), "-q"]) == 0
    got = {round(m.time_s, 3): m for m in _metrics(proc)}
    assert {m.cylinder for m in got.values()} == {1}

    # the independent computation from the CSV's columns: edges by linear interpolation, marks
    # counted from the TDC pulse (index at index_deg), pressure angle by interpolation, polytropic
    # pegging (n = 1.32, -100..-30 deg) by least squares, trapezoidal p dV
    data = np.loadtxt(csv, delimiter=",", skiprows=1)
    ts, e_rev, e_deg = data[:, 0], _numpy_edges(data[:, 0], data[:, 2], 2.5), _numpy_edges(data[:, 0], data[:, 1], 2.5)
    r = np.searchsorted(e_rev, e_deg, side="right") - 1
    ok = r >= 0
    mark = np.arange(e_deg.size) - np.searchsorted(e_deg, e_rev)[np.maximum(r, 0)]
    theta_e = (index_deg + 360.0 * r + mark)[ok]
    te = e_deg[ok]
    p_rel = data[:, 3] * ch.unit_per_volt
    inside = (ts >= te[0]) & (ts <= te[-1])
    theta = np.interp(ts[inside], te, theta_e)
    p_rel = p_rel[inside]
    bore, stroke, rod, cr = 0.0805, 0.0882, 0.1436, 10.3
    local = np.round(np.arange(-360.0, 360.0 + 1e-9, 0.1), 10)
    rad = np.radians(local)
    area = 0.25 * np.pi * bore**2
    x = 0.5 * stroke * (1 - np.cos(rad)) + rod - np.sqrt(rod**2 - (0.5 * stroke * np.sin(rad)) ** 2)
    vol = area * stroke / (cr - 1.0) + area * x
    comp = (local >= -100.0) & (local <= -30.0)
    checked = 0
    for m in got.values():
        centre = m.firing_tdc_deg
        if centre - 360.0 < theta[0] or centre + 360.0 > theta[-1]:
            continue
        # the cycle's firing TDC in the CSV's own angle frame: 720 k (+ 360 when the index
        # revolution is the gas-exchange one), found by the compression peak
        cands = [c for c in (720.0 * np.round((centre - s) / 720.0) + s for s in (0.0, 360.0))]
        p_at = [np.interp(c, theta, p_rel) for c in cands]
        c_tdc = cands[int(np.argmax(p_at))]
        if c_tdc - 360.0 < theta[0] or c_tdc + 360.0 > theta[-1]:
            continue
        p = np.interp(c_tdc + local, theta, p_rel)
        _, intercept = np.polyfit(vol[comp] ** -1.32, p[comp], 1)
        imep = float(np.sum(0.5 * (p[1:] + p[:-1] - 2 * intercept) * np.diff(vol)) / (area * stroke))
        assert m.imep_net_bar == pytest.approx(imep, rel=0.01), (m.cycle, m.imep_net_bar, imep)
        checked += 1
    assert checked >= 6
