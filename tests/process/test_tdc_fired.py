"""The TDC offset from the pressure (`crankpress process` without a stated offset, `crankpress tdc --fired`):
fired or motored as the pressure shows (the recordings here state neither their index angle nor their mode),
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
from crankpress.process.tdc import MOTORED_MAX_ASYMMETRY, find_fired_tdc_offset, pressure_asymmetry
from crankpress.recording.blocks import CycleFlag, CycleMetrics
from crankpress.recording.reader import open_recording
from crankpress.wording import plural

#: Three cylinders, 999 cc, compression ratio 10.5 (not the simulator's default engine).
OTHER = {"engine": {"bore_m": 0.0719, "stroke_m": 0.082, "conrod_m": 0.1375, "compression_ratio": 10.5,
                    "n_cylinders": 3}, "crank_train": {"j0_kg_m2": 0.09}}
#: Four cylinders, firing order 1-3-4-2, CR 11.5.
FOUR = {"engine": {"bore_m": 0.082, "stroke_m": 0.0755, "conrod_m": 0.144, "compression_ratio": 11.5,
                   "n_cylinders": 4, "firing_tdc_deg": (0.0, 540.0, 180.0, 360.0)}, "crank_train": {"j0_kg_m2": 0.12}}
#: The same with every cylinder indicated.
FOUR_INDICATED = {**FOUR, "adc": {"channels": ("p_cyl1", "p_cyl2", "p_cyl3", "p_cyl4")}}
#: (index offset, speed, load, simulator overrides); "d": the frame 1.5 deg off puts the processing's pegging
#: 0.1-0.2 bar off, which the apparent heat release took as heat all through the compression ("combustion too
#: early" for most cylinder-cycles; the rest 2-8 deg off) before the start of combustion was found on each
#: trace pegged on its own compression
CASES = {"a": (-1.5, 1200.0, 15.0, {}), "b": (0.7, 2000.0, 30.0, OTHER), "c": (20.0, 1500.0, 8.0, OTHER),
         "d": (-1.5, 1200.0, 15.0, FOUR_INDICATED)}
#: Motored (fuel cut), the same offsets: (index offset, speed, simulator overrides)
MOTORED = {"ma": (-1.5, 1200.0, {}), "mb": (0.7, 2500.0, OTHER), "mc": (20.0, 1800.0, FOUR)}


class UnstatedBed(SimTestBed):
    """The simulator without its declaration of where the index lies nor of its mode: a recording of an
    engine whose TDC offset nobody measured, that does not say whether it ran fired or motored."""

    def metadata(self):
        md = super().metadata()
        del md["sensors"]["encoder"]["index_angle_deg"]
        del md["test_point"]["mode"]
        return md


def _record(path, phi, rpm, load, over, motored=False, seed=3, cycles=12):
    over = {"adc": {}, **over}
    cfg = SimConfig().replace(encoder={"index_angle_deg": phi}, adc={"sample_rate_hz": 25e3, **over.pop("adc")}, **over)
    if motored:
        cfg = cfg.replace(combustion={"motored": True})
    record(UnstatedBed(cfg, speed_rpm=rpm, load_nm=load, cycles=cycles, seed=seed), path, progress=False)


@pytest.fixture(scope="module")
def fired(tmp_path_factory):
    d = tmp_path_factory.mktemp("fired_tdc")
    for name, (phi, rpm, load, over) in CASES.items():
        _record(d / f"{name}.mcap", phi, rpm, load, over)
    return d


@pytest.fixture(scope="module")
def motored(tmp_path_factory):
    d = tmp_path_factory.mktemp("motored_tdc")
    for name, (phi, rpm, over) in MOTORED.items():
        _record(d / f"{name}.mcap", phi, rpm, 0.0, over, motored=True)
    return d


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(CASES))
def test_process_estimates_the_offset_from_fired_cycles(fired, name, capsys):
    phi = CASES[name][0]
    assert main(["process", str(fired / f"{name}.mcap"), "-o", str(fired / f"{name}_p.mcap"), "-q"]) == 0
    out = " ".join(capsys.readouterr().out.split())  # as read, the lines wrapped to 100 characters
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
    out = " ".join(capsys.readouterr().out.split())  # as read, the lines wrapped to 100 characters
    assert "estimating from the fired cycles" in out
    found = float(re.search(r"tdc_offset_deg = ([-+0-9.]+)", (fired / "c.toml").read_text()).group(1))
    assert abs(found - 20.0) < 0.5


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(MOTORED))
def test_motored_cycles_without_mode_go_to_the_motored_method(motored, name, capsys):
    """No `mode` in the metadata: the pressure's symmetry says motored, and the loss-angle method, centred on
    the cycles' symmetry axes (so 20 deg is found without an engine file), gives the offset and a net IMEP
    near the simulator's (negative: the dyno drives)."""
    phi = MOTORED[name][0]
    path = motored / f"{name}.mcap"
    assert main(["process", str(path), "-o", str(motored / f"{name}_p.mcap"), "-q"]) == 0
    out = " ".join(capsys.readouterr().out.split())  # as read, the lines wrapped to 100 characters
    m = re.search(r"estimated from (\d+) motored cylinder-cycles .*tdc_offset_deg = ([-+0-9.]+) deg", out)
    assert m, out
    est = float(m.group(2))
    print(f"motored {name}: truth {phi:+.2f}, estimate {est:+.2f} from {m.group(1)} cylinder-cycles")
    assert abs(est - phi) < 0.5
    rec = open_recording(motored / f"{name}_p.mcap")
    cyc = [b for b in rec.blocks("/derived/cycles") if isinstance(b, CycleMetrics)]
    truth = rec.metadata["test_point"]["imep_net_bar"]
    assert cyc and not any(b.flags for b in cyc)
    assert abs(np.mean([b.imep_net_bar for b in cyc]) - truth) < 0.05 * abs(truth) + 0.02


@pytest.mark.slow
def test_the_pressure_decides_fired_or_motored(fired, motored):
    """The asymmetry about the best mirror axis, per cylinder-cycle, against the recordings' truth: every
    motored cycle below half the limit, no fired one below it (the limit was chosen on other speeds,
    loads and offsets; docs/processing-pressure.md)."""
    for d, names, is_motored in ((fired, CASES, False), (motored, MOTORED, True)):
        for name in names:
            res = find_fired_tdc_offset(d / f"{name}.mcap")
            assert res.is_motored is is_motored and res.n_classified >= 20
            assert res.n_motored == (res.n_classified if is_motored else 0)
            assert (res.usable() is not None) is is_motored
            if is_motored:
                assert abs(res.motored_offset_deg - names[name][0]) < 2.0  # the rough centre of the motored method
                assert all(float(r.split("departs ")[1].split(" %")[0]) < 50 * MOTORED_MAX_ASYMMETRY
                           for _, _, r in res.rejected if r.startswith("motored"))


def test_pressure_asymmetry_of_constructed_traces():
    x = np.round(np.arange(-180.0, 180.0 + 1e-9, 0.2), 1)
    sym = 1.0 + 20.0 * np.exp(-0.5 * ((x - 3.0) / 30.0) ** 2)
    a, axis = pressure_asymmetry(x, sym)
    assert a < 1e-12 and axis == pytest.approx(3.0)
    fired = sym + 10.0 / (1.0 + np.exp(-(x - 5.0) / 4.0)) * np.exp(-np.maximum(x - 5.0, 0.0) / 80.0)
    assert pressure_asymmetry(x, fired)[0] > 2 * MOTORED_MAX_ASYMMETRY
    assert np.isnan(pressure_asymmetry(x[:900], sym[:900])[0])  # the test span is not covered


@pytest.mark.slow
def test_tdc_on_motored_cycles(motored, capsys):
    """`tdc` on motored cycles whose index lies 20 deg off, without an engine file: the loss-angle method,
    re-centred on the symmetry axes; `--fired` refuses them, naming why."""
    path = motored / "mc.mcap"
    assert main(["tdc", str(path), "-o", str(motored / "mc.toml")]) == 0
    out = " ".join(capsys.readouterr().out.split())  # as read, the lines wrapped to 100 characters
    assert "searching there" in out
    found = float(re.search(r"tdc_offset_deg = ([-+0-9.]+)", (motored / "mc.toml").read_text()).group(1))
    assert abs(found - 20.0) < 0.5
    assert main(["tdc", str(path), "--fired"]) == 2
    err = capsys.readouterr().err
    assert "the pressure shows motored cycles" in err and "without --fired" in err


@pytest.mark.slow
@pytest.mark.parametrize("phi", [-179.8, 179.9])
def test_an_index_half_a_turn_from_tdc(tmp_path, phi, capsys):
    """The index (or tooth 0) about 180 deg from the firing TDC of cylinder 1: the cylinder-cycles' offsets
    scatter across the wrap at +-180 deg, and -179.9 and +179.9 deg are 0.2 deg apart, not 359.8. Before
    their median and spread were taken on the angles as wrapped, the four-cylinder's at -179.5 deg had a
    'spread' of 55 deg and `process` and `tdc --fired` refused the estimate."""
    path = tmp_path / "half.mcap"
    _record(path, phi, 1300.0, 12.0, FOUR_INDICATED, seed=5)
    assert main(["tdc", str(path), "--fired", "-q"]) == 0
    out = " ".join(capsys.readouterr().out.split())  # as read, the lines wrapped to 100 characters
    m = re.search(r"median ([-+0-9.]+) deg, spread ([0-9.]+) deg std over (\d+) cylinder-cycles "
                  r"\(per cylinder: (.*?)\); start", out)
    assert m, out
    est, spread = float(m.group(1)), float(m.group(2))
    assert abs((est - phi + 180.0) % 360.0 - 180.0) < 0.5 and spread < 1.0 and int(m.group(3)) >= 30
    assert -180.0 < est <= 180.0
    per = [float(v) for v in re.findall(r"cyl \d ([-+0-9.]+) \(", m.group(4))]  # each wrapped too
    assert len(per) == 4 and all(-180.0 < v <= 180.0 and abs((v - phi + 180.0) % 360.0 - 180.0) < 1.0 for v in per)
    assert main(["process", str(path), "-o", str(tmp_path / "half_p.mcap"), "-q"]) == 0
    out = " ".join(capsys.readouterr().out.split())
    m = re.search(r"tdc_offset_deg = ([-+0-9.]+) deg \(median; spread ([0-9.]+) deg", out)
    assert m, out
    assert abs(float(m.group(1)) - est) < 0.01 and "TDC_UNKNOWN" not in out


@pytest.mark.slow
@pytest.mark.parametrize("phi", [179.8, -179.9])
def test_motored_index_half_a_turn_from_tdc(tmp_path, phi, capsys):
    """Motored cycles of an index about 180 deg from TDC: the windows centred there put the offsets
    just beyond +-180 deg (+179.8 came out as -180.205); the answer and every method's row lie in
    (-180, 180], a whole turn from before, and still within 0.1 deg of the truth."""
    path = tmp_path / "half_m.mcap"
    _record(path, phi, 1300.0, 0.0, FOUR_INDICATED, motored=True)
    assert main(["tdc", str(path), "-q"]) == 0
    out = capsys.readouterr().out
    est = float(re.search(r"tdc_offset_deg = ([-+0-9.]+):", out).group(1))
    assert -180.0 < est <= 180.0 and abs(est - phi) < 0.1, out
    rows = re.findall(r"^  (?:thermodynamic loss angle|curve symmetry, heat-loss corrected)\s+([-+0-9.]+)", out, re.M)
    assert len(rows) == 2 and all(-180.0 < float(v) <= 180.0 and abs(float(v) - est) < 0.05 for v in rows), out


@pytest.mark.slow
def test_no_estimate_no_plain_figure(tmp_path, capsys):
    """Too few cycles to estimate (one cylinder, three cycles) and no stated offset: every figure is flagged,
    no Pmax or IMEP is printed as a result, by `process` or by `info` of the processed file; `process`
    exits 1 (no usable cycle) and keeps the file for its flags."""
    one = {"engine": {"n_cylinders": 1, "firing_tdc_deg": (0.0,)}, "adc": {"channels": ("p_cyl1", "p_man")}}
    _record(tmp_path / "m.mcap", 5.0, 1500.0, 0.0, one, motored=True, cycles=3)
    assert main(["process", str(tmp_path / "m.mcap"), "-o", str(tmp_path / "m_p.mcap"), "-q"]) == 1
    shown = capsys.readouterr()
    out = " ".join(shown.out.split())
    assert re.search(r"no usable cycle \((every one of the \d+ cylinder-cycles is|the one cylinder-cycle is) flagged",
                     shown.err) and "kept for its flags" in shown.err, shown.err
    assert "none could be estimated" in out and "TDC_UNKNOWN" in out
    assert "no unflagged cylinder-cycle: no Pmax or IMEP printed" in out
    assert not re.search(r"Pmax [-0-9.]+ bar", out) and not re.search(r"IMEP [-0-9.]+ bar", out)
    blocks = [b for b in open_recording(tmp_path / "m_p.mcap").blocks("/derived/cycles")
              if isinstance(b, CycleMetrics)]
    assert blocks and all(b.flags & CycleFlag.TDC_UNKNOWN for b in blocks)
    assert main(["info", str(tmp_path / "m_p.mcap")]) == 0
    out = " ".join(capsys.readouterr().out.split())  # as read, the lines wrapped to 100 characters
    assert f"warning: {len(blocks)} of {plural(len(blocks), 'cylinder-cycle')} flagged TDC_UNKNOWN" in out
    assert "no Pmax or IMEP printed" in out and not re.search(r"Pmax [-0-9.]+ bar", out)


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
    # a dead channel: its last bit toggling (the highest sample 1 quantum above the one at -180 deg), noise
    (lambda th: 0.34 + 0.0183 * (np.round(th * 10).astype(int) % 2), True, CycleFlag.PMAX_AT_PEGGING),
    (lambda th: np.random.default_rng(1).normal(0.0, 0.4, th.size), True, CycleFlag.PMAX_AT_PEGGING),
    # what still compresses: a throttled motored cylinder of CR 8 (0.2 bar at BDC), a rise of 0.6 bar
    (lambda th: _motored(th, 0.2, 8.0), True, 0),
    (lambda th: 0.2 + 0.6 * np.exp(-0.5 * (th / 30.0) ** 2), True, 0),
], ids=["clean", "tdc unknown", "negative pmax", "below pegging", "peak outside window", "dead, last bit",
        "dead, noise", "motored CR 8 at 0.2 bar", "a rise of 0.6 bar"])
def test_each_flag_on_a_constructed_cycle(trace, known, expect):
    assert cycle_flags([_cycle(trace)], MetricsConfig(), known) == [int(expect)]


def _motored(th, p_bdc, cr):
    """A polytropic (n = 1.3) motored trace from ``p_bdc`` at BDC, compression ratio ``cr``."""
    from crankpress.engine import EngineGeometry

    g = EngineGeometry(compression_ratio=cr)
    v = g.cylinder_volume_m3(th)
    return p_bdc * (g.cylinder_volume_m3(np.array([180.0]))[0] / v) ** 1.3


def test_fired_tdc_of_a_dead_trace_is_a_reason_not_an_error():
    """A dead channel (the simulator's four-cylinder with cylinder 1 at the ADC's low rail, the TDC offset
    not stated) pegged on its own compression: a trace of rounding errors, whose start-of-combustion search
    raised an IndexError (`process` exited 3, an internal error). Now: no combustion, as for a constant."""
    from crankpress.engine import EngineGeometry
    from crankpress.process.tdc import analyse_fired_cycle

    levels = np.array([-8.526512829121202e-14, -5.684341886080802e-14, -1.50428469916663e-14,
                       1.3378862438737708e-14, 4.1800571869141715e-14])
    digits = ("223333232333323223223322323322233332333232232323423323323232333233333322333323333333333333"
              "233332323333333332323232322323333332332323333223233222233232333100100110101110110110001101"
              "010001011100100110111010100111000011100011001101000001010011000111110101011101001010100111"
              "110011011110001111111100010011111110000010011110001100100111001010110001011101011011001111"
              "1")
    geom = EngineGeometry(bore_m=0.081, stroke_m=0.0776, conrod_m=0.14, compression_ratio=11.5, n_cylinders=4,
                          firing_tdc_deg=(0.0, 540.0, 180.0, 360.0))
    x = np.arange(-180.0, 181.0)
    for p in (levels[[int(c) for c in digits]], np.zeros(x.size), np.full(x.size, 3.0e-13)):
        got = analyse_fired_cycle(geom, x, p, 0.0)
        assert got == "no combustion (no heat release: a motored cycle)", got


def test_cov_problem():
    assert cov_problem([10.0, 10.5, 9.5]) is None
    assert "at or below 0" in cov_problem([-0.4, 0.1, -0.9])
    assert "above 100" in cov_problem([0.1, 5.0, 0.1, 0.05])
    assert "one cycle" in cov_problem([22.7]) and "one cycle" in cov_problem([22.7, float("nan")])
