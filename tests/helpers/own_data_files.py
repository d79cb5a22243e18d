"""Stand-ins for a user's own recordings (docs/importing.md, "Walk-through"), made from the
simulator: a TDMS file of another engine, its motored run, a scope's text export of a
single-cylinder 60-2 engine and a four-cylinder bench CSV. The mappings are the ones printed
in docs/importing.md (:func:`doc_files`), so the documentation is what the tests run."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from crankpress.acquire.capture import record
from crankpress.acquire.sim.config import SimConfig
from crankpress.acquire.sim.ecu import ToothWheelConfig
from crankpress.acquire.sim.pickup import PickupConfig, pickup_from_truth
from crankpress.acquire.sim.testbed import SimTestBed
from crankpress.recording import blocks as B
from crankpress.recording.reader import open_recording

from .edge_lists import half_moon_edges, truth_arrays, wheel_edges, with_double_edges, write_logic_csv

ROOT = Path(__file__).resolve().parents[2]
TB_HZ = 80e6

#: Case 1: a 999 cc three-cylinder (docs: bed3.toml), index 1.35 deg after firing TDC,
#: free-running counters wrapping 30 ms in, the ADC triggered 43.7 ms after the first edges.
BED3_ENGINE = {"bore_m": 0.0719, "stroke_m": 0.082, "conrod_m": 0.1375, "compression_ratio": 10.0}
BED3_INDEX_DEG = 1.35
BED3_START_TICKS = 2**32 - 2_400_000
BED3_T0_S = 0.0437
BED3_FS = 50e3
BED3_CFG = SimConfig().replace(engine=BED3_ENGINE, crank_train={"j0_kg_m2": 0.085, "reciprocating_mass_kg": 0.33},
                               encoder={"index_angle_deg": BED3_INDEX_DEG, "seed": 12},
                               counters={"start_ticks": BED3_START_TICKS, "jitter_ns": 20.0},
                               adc={"sample_rate_hz": BED3_FS})
BED3_NAMES = {"p_cyl1": "Cylinder 1", "p_cyl2": "Cylinder 2", "p_cyl3": "Cylinder 3", "p_man": "MAP"}

#: Case 3: single-cylinder, 60-2 wheel with its first tooth 83 deg after firing TDC.
SCOPE_FS = 50e3
SCOPE_CFG = SimConfig().replace(engine={"bore_m": 0.084, "stroke_m": 0.09, "conrod_m": 0.152, "compression_ratio": 11.0,
                                        "n_cylinders": 1, "firing_tdc_deg": (0.0,)},
                                crank_train={"j0_kg_m2": 0.16},
                                adc={"channels": ("p_cyl1",), "sample_rate_hz": SCOPE_FS})
SCOPE_WHEEL = PickupConfig(attenuation=0.45, gap_ratio_range=(2.5, 5.0), offset_v=0.25, noise_v=0.01, drift_rel=0.1,
                           first_tooth_deg=83.0, seed=9)

#: Case 4: four cylinders (firing order 1-3-4-2), TDC pulse 0.65 deg before firing TDC.
BENCH_FS = 200e3
BENCH_INDEX_DEG = -0.65
BENCH_CFG = SimConfig().replace(engine={"bore_m": 0.0805, "stroke_m": 0.0882, "conrod_m": 0.1436,
                                        "compression_ratio": 10.3, "n_cylinders": 4,
                                        "firing_tdc_deg": (0.0, 540.0, 180.0, 360.0)},
                                crank_train={"j0_kg_m2": 0.14}, encoder={"index_angle_deg": BENCH_INDEX_DEG},
                                adc={"channels": ("p_cyl1",), "sample_rate_hz": BENCH_FS})


def doc_files(doc: str = "docs/importing.md") -> dict:
    """``{file name: text}`` of the toml blocks of ``doc`` whose first line is ``# file: NAME``."""
    out = {}
    for block in re.findall(r"```toml\n(.*?)```", (ROOT / doc).read_text(), re.S):
        m = re.match(r"# file: (\S+)\n", block)
        if m:
            out[m.group(1)] = block
    return out


def without_engine(mapping: str) -> str:
    """A mapping text with its ``[engine]`` and ``[operating_point]`` tables left out."""
    return re.split(r"^\[engine\]", mapping, flags=re.M)[0]


def _cat(blocks, field):
    return np.concatenate([getattr(b, field) for b in blocks])


def bed3_tdms(path: Path) -> tuple[list, float]:
    """Case 1's TDMS file; returns the simulator's TruthCycles and the trigger's time on the
    simulator's clock (s)."""
    import nptdms

    raw = path.with_name("_bed3_sim.mcap")
    record(SimTestBed(BED3_CFG, speed_rpm=1400, load_nm=16, cycles=16, seed=21), raw, progress=False)
    rec = open_recording(raw)
    truth = list(rec.blocks("/truth/cycles"))
    adc = rec.blocks("/raw/adc")
    n0 = int(round(BED3_T0_S * BED3_FS))
    codes = _cat(adc, "codes")[n0:]
    objs = [nptdms.RootObject({"rig": "bed 3"})]
    for role, name in (("rev", "index"), ("deg", "marks")):
        objs.append(nptdms.ChannelObject("Counters", name, _cat(rec.blocks(f"/raw/encoder/{role}"), "ticks"),
                                         {"timebase_hz": TB_HZ}))
    for j, ch in enumerate(adc[0].channels):  # DAQmx: raw codes, code -> volts as NI_Scale[0]
        props = {"wf_increment": 1.0 / BED3_FS, "unit_string": "V", "NI_Number_Of_Scales": np.int32(1),
                 "NI_Scale[0]_Scale_Type": "Linear", "NI_Scale[0]_Linear_Slope": ch.volts_per_code,
                 "NI_Scale[0]_Linear_Y_Intercept": ch.volts_offset}
        objs.append(nptdms.ChannelObject("ADC", BED3_NAMES[ch.name], np.ascontiguousarray(codes[:, j]), props))
    with nptdms.TdmsWriter(str(path)) as w:
        w.write_segment(objs)
    raw.unlink()
    assert (BED3_START_TICKS + n0 * int(TB_HZ / BED3_FS)) % 2**32 == 1096000  # docs: trigger_ticks
    return truth, n0 / BED3_FS


def bed3_motored(path: Path) -> None:
    """Case 2's motored run of the same engine (same encoder, same index), 1000 rpm."""
    record(SimTestBed(BED3_CFG, speed_rpm=1000, cycles=16, seed=22, mode="motored"), path, progress=False)


def scope_txt(path: Path) -> list:
    """Case 3's tab-separated export (time, pickup volts, pressure volts); returns the TruthCycles."""
    blocks = list(SimTestBed(SCOPE_CFG, speed_rpm=1500, load_nm=5, cycles=26, seed=4).blocks())
    sig = pickup_from_truth(blocks, SCOPE_WHEEL, SCOPE_FS)
    adc = [b for b in blocks if isinstance(b, B.AnalogBlock)]
    ch = adc[0].channels[0]
    volts = _cat(adc, "codes")[:, 0] * ch.volts_per_code + ch.volts_offset
    j0 = int(round(sig.t0_s * SCOPE_FS))
    n = min(sig.volts.size, volts.size - j0)
    rows = np.column_stack([(j0 + np.arange(n)) / SCOPE_FS, sig.volts[:n], volts[j0:j0 + n]])
    with open(path, "w") as f:
        f.write("Time [s]\tPickup [V]\tPressure [V]\n")
        np.savetxt(f, rows, delimiter="\t", fmt=("%.7f", "%.5f", "%.6f"))
    return [b for b in blocks if isinstance(b, B.TruthCycle)]


def _square(t, rising, width_s, tau_s):
    """A 0-5 V pulse train rising at ``rising`` (s), ``width_s`` long, edges of time constant ``tau_s``."""
    k = np.clip(np.searchsorted(rising, t) - 1, 0, rising.size - 1)
    v = np.zeros_like(t)
    for kk in (k, np.minimum(k + 1, rising.size - 1)):
        up = np.clip((t - rising[kk]) / tau_s, -50.0, 50.0)
        down = np.clip((t - rising[kk] - width_s) / tau_s, -50.0, 50.0)
        v = np.maximum(v, 1.0 / (1.0 + np.exp(-up)) / (1.0 + np.exp(down)))
    return 5.0 * v


def bench_signals(fs: float, *, speed_rpm: float, load_nm: float, cycles: int, seed: int,
                  noise_seed: int) -> tuple:
    """Case 4's engine as a bench records it at ``fs``: (time s, A track V, TDC pulse V (both 0-5 V,
    noisy), cylinder 1's volts, the true TDC pulse times s)."""
    cfg = BENCH_CFG.replace(adc={"channels": ("p_cyl1",), "sample_rate_hz": fs})
    bed = SimTestBed(cfg, speed_rpm=speed_rpm, load_nm=load_nm, cycles=cycles, seed=seed, keep_edge_times=True)
    adc = [b for b in bed.blocks() if isinstance(b, B.AnalogBlock)]
    ch = adc[0].channels[0]
    p_volts = _cat(adc, "codes")[:, 0] * ch.volts_per_code + ch.volts_offset
    t = np.arange(p_volts.size) / fs
    rev, deg = bed.truth_edge_times_s("rev"), bed.truth_edge_times_s("deg")
    period = float(np.median(np.diff(deg)))
    rng = np.random.default_rng(noise_seed)
    enc = _square(t, deg, 0.5 * period, 0.6 / fs) + rng.normal(0, 0.05, t.size)
    tdc = _square(t, rev, 3.0 * period, 0.6 / fs) + rng.normal(0, 0.05, t.size)
    return t, enc, tdc, p_volts, rev


def write_bench_csv(path: Path, t, enc, tdc, p_volts, time_fmt: str = "%.8f") -> None:
    """The bench's columns as its CSV export prints them."""
    with open(path, "w") as f:
        f.write("Time [s],Encoder A [V],TDC [V],Pressure [V]\n")
        np.savetxt(f, np.column_stack([t, enc, tdc, p_volts]), delimiter=",", fmt=(time_fmt, "%.4f", "%.4f", "%.6f"))


def bench_csv(path: Path) -> None:
    """Case 4's CSV: time, the sampled A track and TDC pulse (0-5 V, noisy), cylinder 1's volts."""
    t, enc, tdc, p_volts, _ = bench_signals(BENCH_FS, speed_rpm=1300, load_nm=30, cycles=10, seed=6, noise_seed=1)
    write_bench_csv(path, t, enc, tdc, p_volts)


def short_csv(path: Path) -> None:
    """Case 4b's CSV: case 4's engine and columns, 0.2 s at 72 kS/s (two cycles at 1200 rpm), the
    first TDC pulse 150 deg into the data, the time column printed to 1 us (steps of 13 and 14 us)."""
    fs = 72e3
    t, enc, tdc, p_volts, rev = bench_signals(fs, speed_rpm=1200, load_nm=30, cycles=6, seed=9, noise_seed=2)
    i0 = int(np.searchsorted(t, rev[1] - 150.0 / (6.0 * 1200)))  # 150 deg before the second pulse
    rows = slice(i0, i0 + int(round(0.2 * fs)))
    write_bench_csv(path, t[rows] - t[i0], enc[rows], tdc[rows], p_volts[rows], time_fmt="%.6f")


def angle_csv(path: Path) -> None:
    """Case 5's angle-domain export: the pegged (absolute) pressure of a simulated 3-cylinder
    engine at 1600 rpm, 1 deg steps, one row per angle, the cycles stacked with a cycle column."""
    from crankpress.process.offline import process_recording

    raw, der = path.with_name("_angle_source.mcap"), path.with_name("_angle_source_p.mcap")
    record(SimTestBed(speed_rpm=1600, load_nm=25, cycles=6, seed=7), raw, progress=False)
    process_recording(raw, der, step_deg=1.0, progress=False, pegging_method="polytropic")
    cp = sorted((b for _, _, b in open_recording(der).iter_messages(["/derived/pressure"])), key=lambda b: b.cycle)
    with open(path, "w") as f:
        f.write("cycle,Crank angle [deg],P1 [bar],P2 [bar],P3 [bar]\n")
        for b in cp:
            theta = b.theta0_deg - 720 * b.cycle + b.step_deg * np.arange(b.pressure_bar.shape[0])
            np.savetxt(f, np.column_stack([np.full(theta.size, b.cycle), theta, b.pressure_bar]), delimiter=",",
                       fmt=("%d", "%.1f", "%.5f", "%.5f", "%.5f"))


#: The edge-list case (docs: logic.toml): the simulator's three-cylinder engine at 3200 rpm, a
#: 36-1 wheel (reference tooth 77 deg after firing TDC) whose tooth before the gap rises 0.45
#: pitch late, a 3 us double edge every 50 teeth, a half-moon cam rising 100 deg after firing TDC.
LOGIC_WHEEL = {"teeth": 36, "missing": 1, "first_tooth_deg": 77.0}
LOGIC_CAM_DEG = 100.0


def logic_csv(path: Path) -> tuple:
    """The edge-list case's capture; returns the truth (angle, time, speed) and the glitches added."""
    truth = truth_arrays(SimTestBed(speed_rpm=3200, load_nm=15, cycles=14, seed=8).blocks())
    rise, fall, n = with_double_edges(*wheel_edges(truth, ToothWheelConfig(**LOGIC_WHEEL), late_rising_beside_gap=0.45))
    write_logic_csv(path, {"Crank": (rise, fall), "Cam": half_moon_edges(truth, LOGIC_CAM_DEG)})
    return truth, n


def make_walkthrough_files(rec_dir: Path) -> None:
    """Every input file of the walk-through (data and mappings) in ``rec_dir``."""
    rec_dir.mkdir(parents=True, exist_ok=True)
    bed3_tdms(rec_dir / "bed3.tdms")
    bed3_motored(rec_dir / "bed3_motored.mcap")
    scope_txt(rec_dir / "scope.txt")
    bench_csv(rec_dir / "bench.csv")
    short_csv(rec_dir / "short.csv")
    angle_csv(rec_dir / "angle.csv")
    logic_csv(rec_dir / "logic.csv")
    for name, text in doc_files().items():
        (rec_dir / name).write_text(text)
