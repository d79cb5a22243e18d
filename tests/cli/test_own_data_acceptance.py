"""Your own engine, your own data: the acceptance cases, end to end through the CLI.

Each case is a recording of an engine the simulator was not built for, exported the way a
test bed or a scope would export it (TDMS with DAQmx scaling, a tab-separated text export,
a CSV bench export), imported with a mapping that carries the engine description, and
processed; the figures are compared with the simulator's truth or with an independent NumPy
computation from the exported samples.
"""

from __future__ import annotations

import numpy as np
import pytest
from helpers.own_data_files import (
    BED3_INDEX_DEG,
    bed3_tdms,
    bench_csv,
    doc_files,
    scope_txt,
    without_engine,
)

from crankpress.cli import main
from crankpress.recording import blocks as B
from crankpress.recording.reader import open_recording

nptdms = pytest.importorskip("nptdms")
MAPS = doc_files()  # the mappings exactly as docs/importing.md prints them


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


# ---- 1. a foreign three-cylinder engine in a TDMS file with DAQmx scaling -------------------------
@pytest.fixture(scope="module")
def foreign_tdms(tmp_path_factory):
    """Walk-through case 1: free-running counters starting before the trigger, DAQmx scales."""
    d = tmp_path_factory.mktemp("foreign")
    truth, t0 = bed3_tdms(d / "bed3.tdms")
    return d, d / "bed3.tdms", MAPS["bed3.toml"], truth, t0


def test_foreign_engine_tdms_with_engine_table(foreign_tdms, capsys):
    d, tdms, mapping, truth, t0 = foreign_tdms
    (d / "with.toml").write_text(mapping)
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
    (d / "without.toml").write_text(without_engine(mapping))
    assert main(["import", str(tdms), "--map", str(d / "without.toml"), "-o", str(d / "without.mcap"), "-q"]) == 0
    capsys.readouterr()
    assert main(["process", str(d / "without.mcap"), "-o", str(d / "without_p.mcap"), "-q"]) == 0
    shown = capsys.readouterr()
    assert "no engine description" in shown.err and "TDC offset estimated from" in shown.out
    pairs = _match(_metrics(d / "without_p.mcap"), truth, t0)
    angle = np.mean([m.theta_pmax_deg - t.theta_pmax_deg for m, t in pairs])
    # no offset stated: estimated from the fired cycles (with the default geometry, not this engine's),
    # rather than the index taken as TDC, which would put every angle off by the whole offset
    assert abs(angle) < 0.5 < BED3_INDEX_DEG, angle


# ---- 2. a single-cylinder 60-2 engine, tab-separated scope export -------------------------------
@pytest.mark.slow
def test_single_cylinder_60_2_text_export_without_thresholds(tmp_path):
    txt = tmp_path / "scope.txt"
    truth = scope_txt(txt)
    (tmp_path / "scope.toml").write_text(MAPS["scope.toml"])
    out, proc = tmp_path / "scope.mcap", tmp_path / "scope_p.mcap"
    assert main(["import", str(txt), "--map", str(tmp_path / "scope.toml"), "-o", str(out), "-q"]) == 0
    teeth = open_recording(out).blocks("/raw/teeth/crank")
    assert (teeth[0].teeth, teeth[0].missing) == (60, 2)  # detected from the data
    assert main(["process", str(out), "-o", str(proc), "-q"]) == 0
    rec = open_recording(proc)
    excluded = [b for b in rec.blocks("/events") if getattr(b, "kind", "") == "excluded_revolution"] \
        if "/events" in {t.topic for t in rec.topics()} else []
    n_revs = sum(len(b) for b in teeth) // 58
    assert n_revs >= 50 and len(excluded) <= 0.05 * n_revs, [b.detail for b in excluded]
    pairs = _match(_metrics(proc), truth)
    assert len(pairs) >= 20  # the pressure processed into cycles
    pmax = np.array([m.pmax_bar / t.pmax_bar - 1.0 for m, t in pairs])
    angle = np.array([m.theta_pmax_deg - t.theta_pmax_deg for m, t in pairs])
    imep = np.array([m.imep_net_bar / t.imep_net_bar - 1.0 for m, t in pairs])
    assert abs(pmax.mean()) < 0.01 and abs(angle.mean()) < 0.3 and abs(imep.mean()) < 0.03, \
        (pmax.mean(), angle.mean(), imep.mean())


# ---- 3. a four-cylinder bench CSV: sampled 360 ppr track, TDC pulse, cylinder 1 only ------------
def _numpy_edges(t, v, level):
    """Rising crossings of ``level`` by linear interpolation (independent of crankpress)."""
    i = np.flatnonzero((v[:-1] < level) & (v[1:] >= level))
    return t[i] + (level - v[i]) / (v[i + 1] - v[i]) * (t[i + 1] - t[i])


@pytest.mark.slow
def test_four_cylinder_bench_csv_cylinder_1_only(tmp_path):
    csv = tmp_path / "bench.csv"
    bench_csv(csv)
    (tmp_path / "bench.toml").write_text(MAPS["bench.toml"])
    index_deg, unit_per_volt = -0.65, 15.0  # as bench.toml says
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
    p_rel = data[:, 3] * unit_per_volt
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
