"""Angle-domain exports (pressure per crank angle) against the time-domain processing of the same cycles.

A simulated recording is processed in the time domain (0.1 deg grid, polytropic pegging);
the per-cycle pegged pressure of its derived file is written as an export (long, wide and
single-cycle forms, .csv and .xlsx, 0.1 and 1 deg steps, zero not at firing TDC), imported,
processed and its per-cycle figures compared with the time domain's. A 1 deg export is every
tenth sample of the 0.1 deg trace (what an encoder-clocked ADC at 1 deg records: each sample
keeps its own noise); its IMEP differs from the 0.1 deg one by that noise, which sets the bound
(:func:`_imep_noise_bar`).
"""

import functools

import numpy as np
import pytest

from crankpress.acquire.angle_import import AngleSource
from crankpress.acquire.capture import record
from crankpress.acquire.sim.config import SimConfig
from crankpress.acquire.sim.testbed import SimTestBed
from crankpress.acquire.sources import SourceError
from crankpress.cli import main
from crankpress.engine import EngineGeometry
from crankpress.process.metrics import trapezoid_weights
from crankpress.process.offline import process_recording
from crankpress.recording import blocks as B
from crankpress.recording.reader import open_recording

FIELDS = ("pmax_bar", "theta_pmax_deg", "imep_net_bar", "imep_gross_bar", "pmep_bar", "mfb50_deg")
FOUR_CYL = SimConfig().replace(engine={"bore_m": 0.0805, "stroke_m": 0.0882, "conrod_m": 0.1436,
                                       "compression_ratio": 10.3, "n_cylinders": 4,
                                       "firing_tdc_deg": (0.0, 540.0, 180.0, 360.0)},
                               crank_train={"j0_kg_m2": 0.14}, adc={"channels": ("p_cyl1", "p_cyl2", "p_cyl3",
                                                                                "p_cyl4")})
SIX_CYL_TDC = (0.0, 480.0, 240.0, 600.0, 120.0, 360.0)  # firing order 1-5-3-6-2-4
#: A 6-cylinder engine, pressure without sensor noise (the figures at 1 deg are then limited by
#: the sampling alone), at a speed and load other than the default.
SIX_CYL = SimConfig().replace(engine={"bore_m": 0.086, "stroke_m": 0.094, "conrod_m": 0.152,
                                      "compression_ratio": 9.6, "n_cylinders": 6, "firing_tdc_deg": SIX_CYL_TDC},
                              crank_train={"j0_kg_m2": 0.2}, pressure_sensor={"noise_bar": 0.0},
                              adc={"channels": tuple(f"p_cyl{c}" for c in range(1, 7))})
ENGINE6 = """[engine]
bore_mm = 86.0
stroke_mm = 94.0
conrod_mm = 152.0
compression_ratio = 9.6
cylinders = 6
firing_tdc_deg = [0.0, 480.0, 240.0, 600.0, 120.0, 360.0]
[pegging]
method = "absolute"
"""
ENGINE4 = """[engine]
bore_mm = 80.5
stroke_mm = 88.2
conrod_mm = 143.6
compression_ratio = 10.3
cylinders = 4
firing_tdc_deg = [0.0, 540.0, 180.0, 360.0]
[pegging]
method = "polytropic"
"""


def _blocks(path, cls):
    return [b for _, _, b in open_recording(path).iter_messages() if isinstance(b, cls)]


@functools.cache
def _time_domain(tmp_root, name):
    """(per-cycle pressures, metrics by (cycle, cylinder), firing TDCs) of a simulated recording processed in time."""
    cfg, rpm, load, tdc = {"3cyl": (None, 1000.0, 10.0, (0.0, 240.0, 480.0)),
                           "4cyl": (FOUR_CYL, 1850.0, 10.0, (0.0, 540.0, 180.0, 360.0)),
                           "6cyl": (SIX_CYL, 1400.0, 40.0, SIX_CYL_TDC)}[name]
    raw, der = tmp_root / f"{name}.mcap", tmp_root / f"{name}_p.mcap"
    tb = SimTestBed(config=cfg, speed_rpm=rpm, load_nm=load, cycles=8, seed=5) if cfg else SimTestBed(
        speed_rpm=rpm, load_nm=load, cycles=8, seed=5)
    record(tb, raw)
    process_recording(raw, der, step_deg=0.1, progress=False, pegging_method="polytropic")
    # the first and last engine cycles are pegged with a knot held at the record's ends: not exported
    cp = sorted(_blocks(der, B.CylinderPressure), key=lambda b: b.cycle)[1:-1]
    cm = {(b.cycle, b.cylinder): b for b in _blocks(der, B.CycleMetrics)}
    return cp, cm, tdc, rpm


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    return tmp_path_factory.mktemp("angle")


def _export(cp, step_deg, zero_deg):
    """(cycle numbers, file angles (rows,), pressures (cycles, rows, n_cyl)) at ``step_deg``."""
    k = int(round(step_deg / cp[0].step_deg))
    p = np.stack([b.pressure_bar[::k] for b in cp])
    theta = cp[0].theta0_deg - 720 * cp[0].cycle + step_deg * np.arange(p.shape[1]) + zero_deg
    return [b.cycle for b in cp], theta, p


def _write_long(path, cycles, theta, p, with_cycle_column=True):
    n_cyl = p.shape[2]
    with open(path, "w") as f:
        head = ",".join(f"P{c + 1} [bar]" for c in range(n_cyl))
        f.write(("cycle," if with_cycle_column else "") + "CA [deg]," + head + "\n")
        for k, cyc in enumerate(cycles):
            for i, th in enumerate(theta):
                f.write((f"{cyc}," if with_cycle_column else "") + f"{th:.4f},"
                        + ",".join(repr(float(v)) for v in p[k, i]) + "\n")


def _write_xlsx_wide(path, cycles, theta, p):
    import openpyxl

    wb = openpyxl.Workbook()
    ws = wb.active
    ws.title = "pressure"
    n_cyl = p.shape[2]
    ws.append(["CA", *(f"P{c + 1} cycle {k}" for c in range(n_cyl) for k in cycles)])
    for i, th in enumerate(theta):
        ws.append([float(th), *(float(p[j, i, c]) for c in range(n_cyl) for j in range(len(cycles)))])
    wb.save(path)


def _mapping(n_cyl, *, wide=False, cycle_column=True, zero_deg=0.0, speed=None, extra=""):
    lines = ['[angle]', 'column = "CA"' if wide else 'column = "CA [deg]"', f"zero_deg = {zero_deg}"]
    if cycle_column and not wide:
        lines.append('cycle_column = "cycle"')
    if speed is not None:
        lines.append(f"speed_rpm = {speed}")
    for c in range(1, n_cyl + 1):
        lines += [f"[angle.channels.p_cyl{c}]", f'columns = "P{c} cycle *"' if wide else f'column = "P{c} [bar]"']
    return "\n".join(lines) + "\n" + extra


def _angle_metrics(root, tag, export, mapping, args=()):
    m = root / f"{tag}.toml"
    m.write_text(mapping)
    raw, der = root / f"{tag}.mcap", root / f"{tag}_p.mcap"
    assert main(["import", str(export), "--map", str(m), "-o", str(raw), "--quiet", *args]) == 0
    assert main(["process", str(raw), "-o", str(der), "--step", "0.1", "--quiet"]) == 0
    return {(b.cycle, b.cylinder): b for b in _blocks(der, B.CycleMetrics)}


def _inside(cycle, cyl, cycles, tdc, first_deg=None):
    """The cylinder cycle's window, knots and compression fits lie in the exported cycles."""
    lo = 720 * cycles[0] + (first_deg if first_deg is not None else -120 if len(tdc) == 3 else -90)
    hi = lo + 720 * len(cycles)
    f = 720 * cycle + tdc[cyl - 1]
    return f - 905 >= lo and f + 695 <= hi


def _compare(am, cm, cycles, tdc, *, all_cycles=False, tol=1e-3, deg_tol=0.1, fields=FIELDS, bound_bar=None,
             first_deg=None):
    """Compare ``fields``; ``bound_bar`` (field -> bar) replaces the relative tolerance of a field."""
    compared = 0
    for (k, c), a in am.items():
        if not (all_cycles or _inside(k, c, cycles, tdc, first_deg)):
            continue
        t = cm[(k, c)]
        for f in fields:
            va, vt = getattr(a, f), getattr(t, f)
            if f.endswith("_deg"):
                assert abs(va - vt) <= deg_tol, (k, c, f, va, vt)
            elif bound_bar and f in bound_bar:
                assert abs(va - vt) <= bound_bar[f], (k, c, f, va, vt, bound_bar[f])
            else:  # PMEP relative to the cycle's work (it is a small difference of two large ones)
                scale = abs(t.imep_gross_bar) if f == "pmep_bar" else abs(vt)
                assert abs(va - vt) <= tol * scale, (k, c, f, va, vt)
        compared += 1
    return compared


def _noise_sigma_bar(p):
    """White-noise standard deviation of a trace (its rows) from the median |third difference|."""
    d3 = np.abs(np.diff(p, n=3, axis=-1))
    return float(np.median(d3) / 0.6745 / np.sqrt(20.0))


def _imep_noise_bar(geometry, sigma_bar, lo_deg, hi_deg, step_deg=1.0, fine_deg=0.1):
    """Standard deviation of (IMEP from every ``step/fine``-th sample) - (IMEP from all samples), bar,
    for white noise ``sigma_bar`` per sample: the trapezoidal sums' weight difference, sqrt(sum dw^2) sigma."""
    k = int(round(step_deg / fine_deg))

    def w(step):
        th = np.arange(-360.0, 360.0 + step / 2, step)
        i0, i1 = int(round((lo_deg + 360) / step)), int(round((hi_deg + 360) / step)) + 1
        return trapezoid_weights(geometry.cylinder_volume_m3(th), i0, i1) / geometry.swept_volume_m3

    w_fine = w(fine_deg)
    w_coarse = np.zeros_like(w_fine)
    w_coarse[::k] = w(step_deg)
    return float(sigma_bar * np.sqrt(np.sum((w_coarse - w_fine) ** 2)))


def test_long_csv_3cyl_0p1deg_matches_time_domain(root):
    cp, cm, tdc, rpm = _time_domain(root, "3cyl")
    cycles, theta, p = _export(cp, 0.1, 0.0)
    path = root / "long.csv"
    _write_long(path, cycles, theta, p)
    am = _angle_metrics(root, "long", path, _mapping(3, speed=rpm))
    assert {k for k, _ in am} == set(cycles)  # one cycle per firing in the file, numbered as in the file
    assert len(am) == 3 * len(cycles)
    assert _compare(am, cm, cycles, tdc) >= 4
    _compare(am, cm, cycles, tdc, all_cycles=True, tol=5e-3, deg_tol=0.2)  # the ends: periodic extension


def test_long_csv_gets_every_combustion_figure_of_the_time_domain(root):
    """The heat releases, polytropic indices, dp/dtheta, burn durations and the combustion class of an
    import are those of the time domain (the gross heat release within its speed: the file's stated
    speed against each cycle's measured one)."""
    from crankpress.process.metrics import COMBUSTION_FIELDS

    cp, cm, tdc, rpm = _time_domain(root, "3cyl")
    cycles, theta, p = _export(cp, 0.1, 0.0)
    path = root / "long_combustion.csv"
    _write_long(path, cycles, theta, p)
    am = _angle_metrics(root, "long_combustion", path, _mapping(3, speed=rpm))
    fields = tuple(f for f in COMBUSTION_FIELDS if f != "heat_gross_j") + ("combustion",)
    assert _compare(am, cm, cycles, tdc, fields=fields, tol=2e-3, deg_tol=0.1) >= 4
    assert _compare(am, cm, cycles, tdc, fields=("heat_gross_j",), tol=1e-2) >= 4
    assert all(np.isfinite([getattr(a, f) for f in COMBUSTION_FIELDS]).all() for a in am.values())
    assert {a.combustion for a in am.values()} == {B.CombustionClass.NORMAL}


@pytest.mark.parametrize("step_deg", [0.1, 1.0])
def test_wide_xlsx_4cyl_zero_not_at_tdc_matches_time_domain(root, step_deg):
    cp, cm, tdc, rpm = _time_domain(root, "4cyl")
    cycles, theta, p = _export(cp, step_deg, 90.0)  # the file's 90 deg is firing TDC of cylinder 1
    path = root / f"wide{step_deg}.xlsx"
    _write_xlsx_wide(path, cycles, theta, p)
    am = _angle_metrics(root, f"wide{step_deg}", path, _mapping(4, wide=True, zero_deg=90.0) + ENGINE4
                        + f"[operating_point]\nspeed_rpm = {rpm}\n")
    # the wide form has no cycle column: the cycles count from 0
    shifted = {(k + cycles[0], c): v for (k, c), v in am.items()}
    bound = None
    if step_deg == 1.0:  # the IMEPs keep the noise of the samples left: 4 sigma of the closed form
        geo = EngineGeometry(bore_m=0.0805, stroke_m=0.0882, conrod_m=0.1436, compression_ratio=10.3,
                             n_cylinders=4, firing_tdc_deg=tdc)
        sigma = _noise_sigma_bar(np.stack([b.pressure_bar.T for b in cp]))
        assert 0.005 < sigma < 0.03  # the simulator's 0.02 bar sensor noise on the 0.1 deg grid
        net, gross = (4.0 * _imep_noise_bar(geo, sigma, a, b) for a, b in ((-360, 360), (-180, 180)))
        bound = {"imep_net_bar": net, "imep_gross_bar": gross, "pmep_bar": float(np.hypot(net, gross))}
        assert net / np.mean([t.imep_net_bar for t in cm.values()]) < 5e-3  # 1 sigma ~0.09 % of net IMEP here
    assert _compare(shifted, cm, cycles, tdc, bound_bar=bound) >= 4


def test_wide_csv_whose_column_names_carry_a_unit_in_brackets(root):
    """A wide CSV export named 'P1 cycle 3 [psi]' ...: the glob 'P1 cycle * [psi]' takes its
    brackets as written (fnmatch had read '[psi]' as a set of one letter and matched no column:
    the file was refused); in psi, on an axis in rad, it gives the per-cycle figures of the same
    cycles as a long CSV in bar and deg, to the rounding of the unit conversions."""
    cp, _, _, rpm = _time_domain(root, "3cyl")
    cycles, theta, p = _export(cp, 1.0, 0.0)
    _write_long(root / "brk_long.csv", cycles, theta, p)
    long_m = _angle_metrics(root, "brk_long", root / "brk_long.csv", _mapping(3, speed=rpm))
    with open(root / "brk_wide.csv", "w") as f:
        f.write("CA [rad]," + ",".join(f"P{c + 1} cycle {k} [psi]" for c in range(3) for k in cycles) + "\n")
        for i, th in enumerate(theta):
            f.write(repr(float(np.radians(th))) + "," + ",".join(
                repr(float(p[j, i, c]) / 0.0689475729) for c in range(3) for j in range(len(cycles))) + "\n")
    mapping = ['[angle]', 'column = "CA [rad]"', 'unit = "rad"', "zero_deg = 0.0", f"speed_rpm = {rpm}"]
    for c in range(1, 4):
        mapping += [f"[angle.channels.p_cyl{c}]", f'columns = "P{c} cycle * [psi]"', 'unit = "psi"']
    wide_m = _angle_metrics(root, "brk_wide", root / "brk_wide.csv", "\n".join(mapping) + "\n")
    assert len(wide_m) == len(long_m) == 3 * len(cycles)
    for (ka, a), (kb, b) in zip(sorted(long_m.items()), sorted(wide_m.items())):  # the wide cycles count from 0
        assert ka[1] == kb[1] and ka[0] - cycles[0] == kb[0]
        assert abs(b.pmax_bar - a.pmax_bar) < 1e-9 * a.pmax_bar
        assert abs(b.theta_pmax_deg - a.theta_pmax_deg) < 1e-6
        assert abs(b.imep_net_bar - a.imep_net_bar) < 1e-9 * abs(a.imep_net_bar) + 1e-12


def test_six_cylinder_1deg_absolute_long_csv_matches_time_domain(root):
    """A 6-cylinder engine at 1400 rpm and 40 N m, no sensor noise, exported at 1 deg as absolute
    pressure (``[pegging] method = "absolute"``): the figures, heat release included, are those of
    the 0.1 deg time-domain processing, and the pressure is kept as recorded."""
    cp, cm, tdc, rpm = _time_domain(root, "6cyl")
    cycles, theta, p = _export(cp, 1.0, 0.0)
    first_deg = float(theta[0])
    path = root / "six.csv"
    _write_long(path, cycles, theta, p)
    am = _angle_metrics(root, "six", path, _mapping(6, speed=rpm) + ENGINE6)
    fields = tuple(f for f in (*FIELDS, "mfb10_deg", "mfb90_deg") if f != "theta_pmax_deg")
    assert _compare(am, cm, cycles, tdc, fields=fields, first_deg=first_deg) >= 12
    # without sensor noise the quartic's misfit exceeds the noise at 0.1 deg, and the Pmax rule narrows
    # its window there but not at 1 deg (where the third differences carry the signal): measured 0.13 deg
    assert _compare(am, cm, cycles, tdc, fields=("theta_pmax_deg",), deg_tol=0.2, first_deg=first_deg) >= 12
    # absolute: not moved, the highest sample of each window is the file's own value
    for (k, c), a in am.items():
        if not _inside(k, c, cycles, tdc, first_deg):
            continue
        local = theta - first_deg + 720 * cycles[0] + first_deg  # convention angle of each row of cycle 0
        rows = [(j, i) for j, cyc in enumerate(cycles) for i in range(len(theta))
                if -90.0 <= local[i] + 720 * (cyc - cycles[0]) - 720 * k - tdc[c - 1] < 120.0]
        highest = max(p[j, i, c - 1] for j, i in rows)
        assert abs(a.pmax_sample_bar - highest) <= 1e-12 * highest  # (the grid's own samples, to rounding)
    raw = root / "six.mcap"
    assert main(["process", str(raw), "-o", str(root / "six_poly.mcap"), "--pegging", "polytropic", "--quiet"]) == 0
    poly = {(b.cycle, b.cylinder): b for b in _blocks(root / "six_poly.mcap", B.CycleMetrics)}
    moved = [abs(poly[key].pmax_sample_bar - a.pmax_sample_bar) for key, a in am.items() if key in poly]
    assert max(moved) > 1e-4  # pegging again would have moved it (the check above can fail)


@pytest.mark.parametrize("step_deg", [1.0, 0.5])
def test_closed_form_peak_sampled_coarsely_is_unbiased(tmp_path, step_deg):
    """A known trace (a Gaussian peak of 30 bar at 7.3 deg on 1 bar, one cylinder, no pegging):
    Pmax, its angle and the net IMEP from its samples at 1 and 0.5 deg against the closed form."""
    peak_deg, width_deg = 7.3, 20.0

    def p_bar(th):
        return 1.0 + 30.0 * np.exp(-(((th + 360.0) % 720.0 - 360.0 - peak_deg) / width_deg) ** 2)

    theta = np.arange(-360.0, 360.0, step_deg)
    path = tmp_path / "gauss.csv"
    _write_long(path, [0], theta, p_bar(theta)[None, :, None], with_cycle_column=False)
    mapping = _mapping(1, cycle_column=False, speed=1500.0) + (
        "[engine]\nbore_mm = 95.0\nstroke_mm = 100.0\nconrod_mm = 160.0\ncompression_ratio = 17.0\n"
        "cylinders = 1\nfiring_tdc_deg = [0.0]\n[pegging]\nmethod = \"none\"\n")
    am = _angle_metrics(tmp_path, "gauss", path, mapping)
    a = am[(0, 1)]
    assert a.pmax_bar == pytest.approx(31.0, rel=1e-4)
    assert a.theta_pmax_deg == pytest.approx(peak_deg, abs=0.02)
    geo = EngineGeometry(bore_m=0.095, stroke_m=0.1, conrod_m=0.16, compression_ratio=17.0, n_cylinders=1,
                         firing_tdc_deg=(0.0,))
    th = np.linspace(-360.0, 360.0, 720_001)
    v = geo.cylinder_volume_m3(th)
    exact = float(np.sum(0.5 * (p_bar(th[1:]) + p_bar(th[:-1])) * np.diff(v)) / geo.swept_volume_m3)
    assert a.imep_net_bar == pytest.approx(exact, rel=2e-4)


def test_single_cycle_restart_form_and_cli(root, capsys):
    cp, cm, tdc, rpm = _time_domain(root, "3cyl")
    cycles, theta, p = _export(cp, 0.1, 0.0)
    k = 3
    path = root / "single.txt"
    _write_long(path, [cycles[k]], theta, p[k:k + 1], with_cycle_column=False)
    am = _angle_metrics(root, "single", path, _mapping(3, cycle_column=False), args=("--rpm", str(rpm)))
    assert sorted(am) == [(0, 1), (0, 2), (0, 3)]  # every cylinder, its window wrapped in the one cycle
    a, t = am[(0, 1)], cm[(cycles[k], 1)]
    for f in FIELDS:  # cylinder 1's window is the exported cycle: only the pegging knots differ
        assert getattr(a, f) == pytest.approx(getattr(t, f), rel=1e-3, abs=0.1 if f.endswith("deg") else 1e-3)
    capsys.readouterr()
    assert main(["info", str(root / "single.mcap")]) == 0
    out = capsys.readouterr().out
    assert "kind: angle_domain" in out and 'form: "single"' in out
    assert "TDC offset 0 deg" in out  # the axis counts from firing TDC: the offset is known
    assert main(["train", str(root / "single_p.mcap"), "-o", str(root / "m.npz"), "--quiet"]) != 0
    assert "no crank kinematics" in capsys.readouterr().err


def test_long_form_restarting_angle_is_read_like_the_cycle_column(root):
    cp, _cm, _tdc, rpm = _time_domain(root, "3cyl")
    cycles, theta, p = _export(cp, 1.0, -30.0)
    path = root / "restart.csv"
    _write_long(path, cycles, theta, p, with_cycle_column=False)
    (root / "restart.toml").write_text(_mapping(3, cycle_column=False, zero_deg=-30.0, speed=rpm))
    src = AngleSource(path, root / "restart.toml")
    assert (src.n_cycles, src.rows_per_cycle, src.step_deg, src.form) == (len(cycles), 720, 1.0, "long")
    assert src.first_deg == pytest.approx(-120.0)
    got = np.concatenate([b.codes for b in src.blocks()])
    np.testing.assert_array_equal(got, p.reshape(-1, 3))  # stored as in the file


@pytest.mark.parametrize("edit, needle", [
    (lambda lines: lines.__setitem__(5, lines[5].replace(lines[5].split(",")[1], "-999", 1)), "line 6"),
    (lambda lines: lines.pop(100), "ragged"),
    (lambda lines: lines.__setitem__(0, lines[0].replace("P2 [bar]", "P9")), "'P2 [bar]' is not in the file"),
])
def test_bad_export_names_file_and_line(root, edit, needle):
    cp, _cm, _tdc, rpm = _time_domain(root, "3cyl")
    cycles, theta, p = _export(cp, 1.0, 0.0)
    path = root / "bad.csv"
    _write_long(path, cycles[:3], theta, p[:3])
    lines = path.read_text().splitlines()
    edit(lines)
    path.write_text("\n".join(lines) + "\n")
    (root / "bad.toml").write_text(_mapping(3, speed=rpm))
    with pytest.raises(SourceError, match="bad.csv") as exc:
        AngleSource(path, root / "bad.toml")
    assert needle in str(exc.value)


def test_an_angle_mapping_on_a_file_it_cannot_read_says_which_files_it_reads(tmp_path, capsys):
    """A TDMS file with an [angle] mapping was read as text (`cannot be read as text: 'utf-8' codec
    can't decode byte 0xff`); it is refused naming the file, its suffix and the readable ones."""
    from nptdms import ChannelObject, TdmsWriter

    path = tmp_path / "angle.tdms"
    theta = np.arange(0.0, 720.0, 1.0)
    with TdmsWriter(path) as w:
        w.write_segment([ChannelObject("Angle", "CA [deg]", theta),
                         ChannelObject("Angle", "P1 [bar]", 1.0 + np.exp(-(((theta - 360.0) / 30.0) ** 2)))])
    (tmp_path / "angle.toml").write_text(_mapping(1, cycle_column=False, speed=1500))
    assert main(["import", str(path), "--map", str(tmp_path / "angle.toml"), "-o", str(tmp_path / "a.mcap")]) == 2
    err = capsys.readouterr().err
    assert "angle.tdms" in err and "not .tdms" in err and ".csv" in err and ".mf4" in err and "utf-8" not in err
    assert not (tmp_path / "a.mcap").exists()


@pytest.mark.parametrize(("engine", "file_tdc_deg"), [("4cyl", 25.0), ("4cyl", 360.0), ("6cyl", -30.0),
                                                      ("3cyl", 0.0), ("6cyl", 0.0)])
def test_an_exports_zero_is_checked_against_its_fired_cycles(root, capsys, engine, file_tdc_deg):
    """An export whose firing TDC of cylinder 1 lies at ``file_tdc_deg`` of its angle, mapped with
    zero_deg = 0 (the default; the user did not know): `process` names the zero_deg to set, found from
    the fired cycles to within 0.5 deg (also a zero off by the gas-exchange TDC's 360 deg, beyond the
    fit's range), and the bad pegging that follows is not blamed on the sensor; a right zero is not
    warned about (3, 4 and 6 cylinders, polytropic and absolute pegging)."""
    cp, cm, tdc, rpm = _time_domain(root, engine)
    n_cyl = len(tdc)
    cycles, theta, p = _export(cp, 1.0, file_tdc_deg)
    tag = f"zero{engine}{file_tdc_deg:g}"
    path = root / f"{tag}.csv"
    _write_long(path, cycles, theta, p)
    extra = {"4cyl": ENGINE4, "6cyl": ENGINE6, "3cyl": ""}[engine]
    (root / f"{tag}.toml").write_text(_mapping(n_cyl, speed=rpm) + extra)
    raw = root / f"{tag}.mcap"
    assert main(["import", str(path), "--map", str(root / f"{tag}.toml"), "-o", str(raw), "--quiet"]) == 0
    capsys.readouterr()
    # a zero off by the gas-exchange TDC puts each Pmax window on the gas exchange: no compression seen in
    # any cycle, so none is usable (exit 1, the file kept for its flags) and the zero to set is named
    status = main(["process", str(raw), "-o", str(root / f"{tag}_p.mcap"), "--step", "0.1"])
    assert status == (1 if file_tdc_deg == 360.0 else 0)
    out = " ".join(capsys.readouterr().out.split())
    if file_tdc_deg == 360.0:  # one line for the cylinders together, the TDC before the channels
        assert out.count("show no compression") == 1 and "of every cylinder" in out and \
            out.index("check the TDC offset") < out.index("each channel's cable"), out
    if file_tdc_deg == 0.0:
        assert "zero_deg" not in out
        return
    import re

    said = re.search(r"set zero_deg = (-?[0-9.]+) in the mapping's \[angle\] table", out)
    assert said is not None, out
    assert abs((float(said.group(1)) - file_tdc_deg + 360.0) % 720.0 - 360.0) < 0.5
    assert "the pegged cylinder pressure at intake BDC reads" not in out  # it follows from the zero: not said beside it
