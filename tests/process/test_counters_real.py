"""Counters as real hardware delivers them: free-running edge timestamps that start before or
after the trigger, in either order and across a 32-bit wrap; period trains with a first-edge
tick; bad counter channels refused by name."""

import re
from pathlib import Path

import numpy as np
import pytest
from helpers.oracles_process import revolutions_step_reference

nptdms = pytest.importorskip("nptdms")

from crankpress.acquire.capture import record  # noqa: E402
from crankpress.acquire.import_map import ImportMap, place_counters  # noqa: E402
from crankpress.acquire.sim.config import SimConfig  # noqa: E402
from crankpress.acquire.sim.testbed import SimTestBed  # noqa: E402
from crankpress.acquire.sources import SourceError  # noqa: E402
from crankpress.acquire.tdms_import import TdmsSource  # noqa: E402
from crankpress.cli import main  # noqa: E402
from crankpress.process.calibration import EncoderCalibration  # noqa: E402
from crankpress.process.edges import EdgeTimes, counter_origin_from_metadata, edges_init, edges_step  # noqa: E402
from crankpress.process.offline import process_recording  # noqa: E402
from crankpress.process.revolutions import RevolutionState, revolutions_step  # noqa: E402
from crankpress.recording.blocks import CounterKind  # noqa: E402
from crankpress.recording.reader import open_recording  # noqa: E402

FS_HZ = 20e3
TB_HZ = 80e6
TICKS_PER_SAMPLE = int(TB_HZ / FS_HZ)
#: The counter wraps 15 ms after the trigger.
START_TICKS = 2**32 - int(0.015 * TB_HZ)
CONFIG = SimConfig().replace(
    engine={"bore_m": 0.0719, "stroke_m": 0.082, "conrod_m": 0.1375, "compression_ratio": 10.5},
    crank_train={"j0_kg_m2": 0.09}, encoder={"index_angle_deg": 0.8, "seed": 9},
    counters={"start_ticks": START_TICKS, "jitter_ns": 25.0}, adc={"sample_rate_hz": FS_HZ})

ADC_NAMES = {"p_cyl1": "Cylinder 1", "p_cyl2": "Cylinder 2", "p_cyl3": "Cylinder 3", "p_man": "MAP"}
MAP = "".join(f'[analog.channels.{r}]\ngroup = "ADC"\nchannel = "{n}"\n' for r, n in ADC_NAMES.items())


def _counter_map(rev="", deg="", top=""):
    return (f"[counters]\n{top}\n[counters.rev]\ngroup = 'Encoder'\nchannel = 'rev'\n{rev}\n"
            f"[counters.deg]\ngroup = 'Encoder'\nchannel = 'deg'\n{deg}\n" + MAP)


def _doc_mapping(trigger_ticks):
    """The first mapping of docs/importing.md, "Free-running counters and period counters", with
    this run's counter value at the trigger."""
    doc = (Path(__file__).resolve().parents[2] / "docs" / "importing.md").read_text()
    section = doc[doc.index("### Free-running counters and period counters"):]
    block = re.search(r"```toml\n(.*?)```", section, re.S).group(1)
    assert "trigger_ticks = 3203456" in block
    return block.replace("trigger_ticks = 3203456", f"trigger_ticks = {trigger_ticks}")


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    """The simulated run (non-default engine and encoder, 25 ns edge jitter, a wrap at 15 ms),
    its raw arrays, and the cycles and kinematics of its plain TDMS import."""
    d = tmp_path_factory.mktemp("counters")
    raw = d / "orig.mcap"
    record(SimTestBed(CONFIG, speed_rpm=1500.0, load_nm=12.0, cycles=7, seed=4), raw, progress=False)
    rec = open_recording(raw)
    arrays = {role: np.concatenate([b.ticks for b in rec.blocks(f"/raw/encoder/{role}")]) for role in ("rev", "deg")}
    adc = rec.blocks("/raw/adc")
    arrays["codes"] = np.concatenate([b.codes for b in adc])
    arrays["channels"] = adc[0].channels
    # the reference: the same arrays imported as they are, with the simulator's counter value at
    # the trigger (with jitter the first 1 ppr edge is latched a few ticks off it)
    _, want = _import_and_process(d, "plain", (arrays, arrays["rev"], arrays["deg"], arrays["codes"]),
                                  _counter_map(top=f"trigger_ticks = {START_TICKS}"))
    return d, arrays, want


def _results(path):
    rec = open_recording(path)
    cycles = {(c.cycle, c.cylinder): c for c in rec.blocks("/derived/cycles")}
    kin = {}
    for k in rec.blocks("/derived/kinematics"):
        ang = (k.first_index + np.arange(len(k.t_s))) * k.step_deg + k.frame_offset_deg
        kin.update(zip(np.round(ang, 6).tolist(), zip(k.t_s.tolist(), k.omega_rad_s.tolist(), strict=True),
                       strict=True))
    return cycles, kin


def _write_tdms(path, arrays, rev, deg, codes, rev_props=None, deg_props=None, dtype=np.uint32):
    objs = [nptdms.RootObject({"rig": "sim"})]
    objs.append(nptdms.ChannelObject("Encoder", "rev", np.asarray(rev).astype(np.uint32),
                                     {"timebase_hz": TB_HZ, **(rev_props or {})}))
    objs.append(nptdms.ChannelObject("Encoder", "deg", np.asarray(deg).astype(dtype),
                                     {"timebase_hz": TB_HZ, **(deg_props or {})}))
    for j, ch in enumerate(arrays["channels"]):
        props = {"volts_per_code": ch.volts_per_code, "volts_offset": ch.volts_offset,
                 "unit_per_volt": ch.unit_per_volt, "unit_offset": ch.unit_offset,
                 "unit_string": ch.unit, "wf_increment": 1.0 / FS_HZ}
        objs.append(nptdms.ChannelObject("ADC", ADC_NAMES[ch.name], np.ascontiguousarray(codes[:, j]), props))
    with nptdms.TdmsWriter(str(path)) as w:
        w.write_segment(objs)
    return path


def _import_and_process(d, name, tdms_args, mapping):
    tdms = _write_tdms(d / f"{name}.tdms", *tdms_args)
    m = d / f"{name}.toml"
    m.write_text(mapping)
    out = d / f"{name}.mcap"
    assert main(["import", str(tdms), "--map", str(m), "-o", str(out), "-q"]) == 0
    process_recording(out, d / f"{name}_p.mcap", progress=False)
    return open_recording(out), _results(d / f"{name}_p.mcap")


def _assert_same_results(got, want, shift_s, min_cycles):
    """Cycle metrics and kinematics equal those of the reference import (times moved by ``shift_s``).

    Cycles are matched by time: with the first 1 ppr edges dropped, the angle frame (counted
    from the first recorded 1 ppr edge) may move by whole cycles (720 deg).
    """
    (cyc, kin), (cyc0, kin0) = got, want
    by_time = {(c.cylinder, round((c.time_s - shift_s) * 1e3)): c for c in cyc0.values()}
    pairs = [(c, by_time[(c.cylinder, round(c.time_s * 1e3))]) for c in cyc.values()
             if (c.cylinder, round(c.time_s * 1e3)) in by_time]
    assert len(pairs) >= min_cycles, (len(pairs), sorted(cyc), sorted(cyc0))
    frame = {b.firing_tdc_deg - a.firing_tdc_deg for a, b in pairs}
    assert len(frame) == 1 and next(iter(frame)) % 720.0 == 0.0, frame
    shift_deg = next(iter(frame))
    # a first or last cycle of either recording is pegged with its knot held at the record's end
    # (the neighbour's knot lies outside it), the other's with the neighbour: net IMEP within 0.2 %
    def ends(rec):
        span = {}
        for c in rec.values():
            lo, hi = span.get(c.cylinder, (c.cycle, c.cycle))
            span[c.cylinder] = (min(lo, c.cycle), max(hi, c.cycle))
        return {(cyl, k) for cyl, ks in span.items() for k in ks}

    ends_got, ends_want = ends(cyc), ends(cyc0)
    for a, b in pairs:
        assert a.pmax_bar == pytest.approx(b.pmax_bar, rel=1e-7)
        assert a.theta_pmax_deg == pytest.approx(b.theta_pmax_deg, abs=1e-6)
        at_end = (a.cylinder, a.cycle) in ends_got or (b.cylinder, b.cycle) in ends_want
        assert a.imep_net_bar == pytest.approx(b.imep_net_bar, rel=2e-3 if at_end else 1e-6)
        assert a.mfb50_deg == pytest.approx(b.mfb50_deg, abs=1e-5)
        assert a.time_s == pytest.approx(b.time_s - shift_s, abs=1e-9)
    # kinematics away from the ends of the runs (the order filter's edge transients differ there)
    ang = np.array(sorted(a for a in kin if round(a + shift_deg, 6) in kin0))
    inner = ang[(ang > ang[0] + 720.0) & (ang < ang[-1] - 720.0)]
    assert inner.size > 1000
    t = np.array([kin[a][0] for a in inner])
    t0 = np.array([kin0[round(a + shift_deg, 6)][0] for a in inner])
    np.testing.assert_allclose(t, t0 - shift_s, atol=1e-12)
    w = np.array([kin[a][1] for a in inner])
    w0 = np.array([kin0[round(a + shift_deg, 6)][1] for a in inner])
    np.testing.assert_allclose(w, w0, rtol=1e-9)


def _since_trigger(raw):
    """Ticks since the simulator's trigger (signed: with jitter the first 1 ppr edge may come first)."""
    return (raw.astype(np.int64) - START_TICKS + 2**31) % 2**32 - 2**31


def _first_deg_after(arrays, k_rev):
    """Index of the first fine edge after 1 ppr edge ``k_rev`` (wrap-aware)."""
    r = np.int64(arrays["rev"][k_rev])
    d = (arrays["deg"].astype(np.int64) - r) % 2**32
    return int(np.argmax(d < 2**31))


@pytest.mark.parametrize("case", ["before, rev first", "before, deg first", "after, rev first",
                                  "after, deg first"])
def test_free_running_trains_on_one_time_axis(base, case):
    """Trains starting before or after the trigger, in either order, with the trigger across the wrap."""
    d, arrays, want = base
    rev, deg, codes = arrays["rev"], arrays["deg"], arrays["codes"]
    n_drop = 600  # 30 ms of ADC samples: the trigger (t = 0 of the ADC) moves past the wrap
    rev_props, top = {}, ""
    if case.startswith("before"):
        trigger = (START_TICKS + n_drop * TICKS_PER_SAMPLE) % 2**32
        codes, shift_s = codes[n_drop:], n_drop / FS_HZ
        top = f"trigger_ticks = {trigger}"
        if case.endswith("deg first"):
            rev = rev[1:]
    else:  # the counters start after the trigger, which stays at ADC sample 0
        shift_s = 0.0
        rev_props = {"trigger_ticks": START_TICKS}  # the channel property is recognised
        rev = rev[1:]
        deg = deg[_first_deg_after(arrays, 1) + (37 if case.endswith("deg first") else 0):]
        if case.endswith("deg first"):
            rev = rev[1:]
    mapping = _doc_mapping(trigger) if case == "before, deg first" else _counter_map(top=top)
    imp, got = _import_and_process(d, case.replace(", ", "_").replace(" ", "_"),
                                   (arrays, rev, deg, codes, rev_props), mapping)
    first_t = {r: imp.blocks(f"/raw/encoder/{r}")[0].time_s for r in ("rev", "deg")}
    assert abs(first_t["rev"]) < 0.2 and abs(first_t["deg"]) < 0.2  # not 53.7 s late
    assert (first_t["deg"] < first_t["rev"]) == case.endswith("deg first")
    assert (min(first_t.values()) < 0) == case.startswith("before")
    _assert_same_results(got, want, shift_s, min_cycles=10)


def test_period_trains_keep_their_phase_with_first_edge_ticks(base):
    """Periods plus the first edge's tick (mapping key for one train, channel property for the other)
    give the same edges, hence the same results, as the edge timestamps."""
    d, arrays, want = base
    ticks = {r: _since_trigger(arrays[r]) for r in ("rev", "deg")}
    first = {r: int(ticks[r][0]) for r in ticks}
    assert first["rev"] != first["deg"]
    periods = {r: np.diff(ticks[r]) for r in ticks}
    mapping = _counter_map(rev=f"kind = 'period'\nfirst_edge_ticks = {first['rev']}", deg="kind = 'period'")
    imp, got = _import_and_process(d, "period", (arrays, periods["rev"], periods["deg"], arrays["codes"], {},
                                                 {"first_edge_ticks": first["deg"]}), mapping)
    assert {b.kind for b in imp.blocks("/raw/encoder/deg")} == {CounterKind.PERIOD}
    counters = imp.metadata["sensors"]["counters"]
    assert counters["rev"]["first_edge_ticks"] == first["rev"] and counters["deg"]["first_edge_ticks"] == first["deg"]
    _assert_same_results(got, want, 0.0, min_cycles=12)
    # without a first edge on either train their phase is unknown: refused, naming the key
    m = d / "period_bad.toml"
    m.write_text(_counter_map(rev="kind = 'period'", deg="kind = 'period'"))
    tdms = _write_tdms(d / "period_bad.tdms", arrays, periods["rev"], periods["deg"], arrays["codes"])
    with pytest.raises(SourceError, match=r"counters.rev: and counters.deg are both period trains without "
                                          r"first_edge_ticks.*add first_edge_ticks"):
        list(TdmsSource(tdms, m).blocks())


def _reader(channels):
    def read(where, table):
        return channels[table["channel"]]
    return read


def test_placement_rules_on_synthetic_trains():
    """Closed-form placement: wrap-aware first values, default trigger, period alignment."""
    tb, mod = 1e6, 2**32
    deg = (np.arange(20, dtype=np.int64) * 1000 + mod - 4500) % mod  # wraps at edge 5
    rev = np.array([mod - 500, 9500], dtype=np.int64) % mod  # first 1 ppr edge after deg edge 3
    chans = {"rev": (rev.astype(np.uint32), {"timebase_hz": tb}, None),
             "deg": (deg.astype(np.uint32), {"timebase_hz": tb}, None)}
    m = ImportMap(counters={"rev": {"channel": "rev"}, "deg": {"channel": "deg"}})
    pl = place_counters(m, _reader(chans))
    t = {tr.role: tr.t_s for tr in pl.trains}
    assert pl.metadata == {"trigger_ticks": mod - 500}  # default: the first 1 ppr edge
    np.testing.assert_allclose(t["rev"], [0.0, 10000 / tb])
    np.testing.assert_allclose(t["deg"], (np.arange(20) * 1000 - 4000) / tb)  # 4 ms before the trigger
    # the trigger given, after the wrap: both trains start before it
    m.counter_trigger_ticks = 1500
    t = {tr.role: tr.t_s for tr in place_counters(m, _reader(chans)).trains}
    np.testing.assert_allclose(t["rev"], [-2000 / tb, 8000 / tb])
    # a period train without first_edge_ticks opens at the other train's first edge
    m = ImportMap(counters={"rev": {"channel": "rev"}, "deg": {"channel": "p", "kind": "period"}})
    chans["p"] = (np.full(5, 1000, np.uint32), {"timebase_hz": tb}, None)
    pl = place_counters(m, _reader(chans))
    np.testing.assert_allclose({tr.role: tr.t_s for tr in pl.trains}["deg"], np.arange(1, 6) * 1000 / tb)
    assert pl.metadata["deg"] == {"first_edge_ticks": 0}


@pytest.mark.parametrize("fault, match", [
    ("backwards", r"counters.deg: value \d+ at index 1234 is not after the previous value \d+ "
                  r"\(a step of -\d+ ticks, modulo 2\*\*32\): edge timestamps must increase"),
    ("repeated", r"counters.deg: value \d+ at index 900 is not after the previous value"),
    ("uint16", r"counters.deg: channel has dtype uint16, not uint32: say the counter width with bits = N in "
               r"\[counters.deg\] \(e.g. bits = 16"),
    ("int32 negative", r"counters.deg: value -7 at index 3 is outside 0 .. 2\*\*32 - 1"),
])
def test_bad_counters_are_refused_with_channel_and_index(base, tmp_path, fault, match):
    d, arrays, _ = base
    deg, dtype, extra = arrays["deg"].astype(np.int64), np.uint32, ""
    if fault == "backwards":
        deg[1234] = deg[1233] - 5
    elif fault == "repeated":
        deg[900] = deg[899]
    elif fault == "uint16":
        deg, dtype = deg % 2**16, np.uint16
    else:
        deg, dtype, extra = deg % 2**31, np.int32, "bits = 32"
        deg[3] = -7
    tdms = _write_tdms(tmp_path / "bad.tdms", arrays, arrays["rev"], deg.astype(dtype), arrays["codes"], dtype=dtype)
    m = tmp_path / "bad.toml"
    m.write_text(_counter_map(deg=extra))
    with pytest.raises(SourceError, match=match):
        list(TdmsSource(tdms, m).blocks())


def test_uint16_counters_with_bits_are_unwrapped(base, tmp_path):
    """A 16-bit counter (stated with bits = 16) wraps every 0.8 ms at 80 MHz and still gives the edges."""
    d, arrays, _ = base
    deg16 = (arrays["deg"].astype(np.int64) % 2**16).astype(np.uint16)
    rev = arrays["rev"][:3]
    codes = arrays["codes"][:int(0.23 * FS_HZ)]  # over the 2000 edges' 0.22 s (samples and edges agree in span)
    tdms = _write_tdms(tmp_path / "u16.tdms", arrays, rev, deg16[:2000], codes, dtype=np.uint16)
    m = tmp_path / "u16.toml"
    m.write_text(_counter_map(deg="bits = 16"))  # default trigger: the first 1 ppr edge (32 bits)
    src = TdmsSource(tdms, m)
    t = {tr.role: tr.t_s for tr in place_counters(src.map, src._read).trains}
    want = _since_trigger(arrays["deg"][:2000]) - _since_trigger(rev[:1])
    np.testing.assert_array_equal(np.round(t["deg"] * TB_HZ).astype(np.int64), want)
    assert {b.bits for b in src.blocks() if getattr(b, "channel", "") == "deg"} == {16}


# ---- the index on a degree mark, and calibrate's refusal -------------------------------------------

def _coast(tmp_path, name, **cfg):
    """A recorded coast-down of the given simulator settings, and its test bed (for the truth)."""
    sim = SimTestBed(SimConfig().replace(**cfg), mode="coast_down", seed=5)
    path = tmp_path / f"{name}.mcap"
    record(sim, path, progress=False)
    return path, sim


def _strict_counts(rev, deg):
    """Marks per revolution by strict ordering (fine edges at or after each 1 ppr edge)."""
    return np.diff(np.searchsorted(deg, rev))


def test_index_on_mark_with_jitter_keeps_every_revolution(tmp_path):
    """Jitter puts mark 0 before or after the coincident index at random: strict ordering would give
    359 or 361 marks; the rule assigns mark 0 by position, the kernel matching its NumPy oracle."""
    path, sim = _coast(tmp_path, "coin", encoder={"index_on_mark": True}, counters={"jitter_ns": 40.0})
    assert sim.encoder_error_deg[0] == 0.0 and abs(sim.encoder_error_deg.mean()) < 1e-15
    blocks = open_recording(path).blocks("/raw/encoder/rev") + open_recording(path).blocks("/raw/encoder/deg")
    blocks.sort(key=lambda b: b.time_s)
    origin = counter_origin_from_metadata(open_recording(path).metadata)
    e_state, ra, rb = edges_init(origin), RevolutionState(), RevolutionState()
    got, ref, ticks = [], [], {"rev": [], "deg": []}
    for b in blocks:
        e_state, e = edges_step(e_state, b)
        ticks[e.channel].append(e.ticks)
        ra, x = revolutions_step(ra, e)
        rb, y = revolutions_step_reference(rb, e)
        got.append(x)
        ref.append(y)
    rev, deg = np.concatenate(ticks["rev"]), np.concatenate(ticks["deg"])
    counts = _strict_counts(rev, deg)
    assert {359, 361} <= set(counts.tolist())  # the case is exercised: strict ordering fails
    valid = np.concatenate([x.valid for x in got])
    assert valid.size == rev.size - 1 and valid.all()
    for x, y in zip(got, ref, strict=True):
        np.testing.assert_array_equal(x.mark_ticks, y.mark_ticks)
        assert x.reasons == y.reasons
    # chunk-size invariance: all edges in one go give the same revolutions
    st, _ = revolutions_step(RevolutionState(), EdgeTimes("rev", 0, rev, 80e6))
    _, whole = revolutions_step(st, EdgeTimes("deg", 0, deg, 80e6))
    n = len(whole)
    np.testing.assert_array_equal(whole.mark_ticks, np.concatenate([x.mark_ticks for x in got])[:n])
    marks = np.concatenate([x.mark_ticks for x in got])
    before = marks[:, 0] < np.concatenate([x.start_ticks for x in got])
    assert 0 < before.sum() < before.size  # mark 0 on both sides of the index
    # a real glitch is still flagged: one fine edge displaced by half a pitch
    deg2 = deg.copy()
    k = int(np.searchsorted(deg2, rev[4])) + 100
    deg2[k] = (deg2[k] + deg2[k + 1]) // 2
    st, _ = revolutions_step(RevolutionState(), EdgeTimes("rev", 0, rev, 80e6))
    _, out = revolutions_step(st, EdgeTimes("deg", 0, deg2, 80e6))
    assert [r for r, _ in out.reasons] == [4] and "counter glitch" in out.reasons[0][1]


@pytest.mark.parametrize("encoder", [{"index_on_mark": True},
                                     {"index_on_mark": True, "seed": 31, "error_rms_deg": 0.015, "ppr": 720,
                                      "harmonic_fraction": 0.8}])
def test_calibrate_with_the_index_on_a_mark(tmp_path, capsys, encoder):
    """Coincident index/mark with 40 ns jitter: the table's residual against the true marks is within
    5 % of the pattern's RMS, and calibrate prints the residual it expects."""
    path, sim = _coast(tmp_path, "coin", encoder=encoder, counters={"jitter_ns": 40.0})
    out = tmp_path / "enc.json"
    assert main(["calibrate", str(path), "-o", str(out)]) == 0
    printed = capsys.readouterr().out
    cal = EncoderCalibration.load(out, ppr=encoder.get("ppr", 360))
    pattern = sim.encoder_error_deg
    resid = cal.mark_deg - sim.mark_deg
    resid_rms = float(np.sqrt(np.mean(resid**2)))
    assert resid_rms < 0.05 * pattern.std(), (resid_rms, pattern.std())
    assert f"expected residual of the table: {cal.std_error_rms_deg:.5f} deg RMS" in printed
    assert cal.spread_rms_deg < float(np.std(cal.mark_deg - np.arange(cal.ppr) * 360.0 / cal.ppr))


def test_calibrate_refuses_an_inconsistent_coast_down(tmp_path, capsys):
    """Heavy timing jitter (the marks scatter more between revolutions than the pattern): refused,
    exit status non-zero, nothing written, the message says why and what to check."""
    path, _ = _coast(tmp_path, "jittery", counters={"jitter_ns": 15000.0})
    out = tmp_path / "enc.json"
    assert main(["calibrate", str(path), "-o", str(out)]) != 0
    err = capsys.readouterr().err
    assert not out.exists()
    assert re.search(r"the marks scatter 0\.\d+ deg RMS between the \d+ revolutions, larger than the 0\.\d+ deg RMS "
                     r"table they would give; no table written\. Are marks miscounted \(an index on a degree "
                     r"mark\)", err), err
