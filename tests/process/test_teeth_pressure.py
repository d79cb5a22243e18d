"""Cylinder pressure on the tooth-wheel path: teeth + ADC -> cycles, against the simulator's truth.

The tooth blocks are the simulator's true tooth times (a 60-2 and a 36-1 wheel on a
non-default engine, the reference tooth far from TDC), latched by a wrapping timer with
edge jitter, as an importer of a sampled pickup signal writes them; the analogue blocks
are the same run's. ``PYTHONPATH=tests python tests/process/test_teeth_pressure.py`` prints the accuracy table of
docs/processing.md.
"""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest

from crankpress.acquire.sampled_edges import tooth_block
from crankpress.acquire.sim.config import SimConfig
from crankpress.acquire.sim.ecu import ToothWheelConfig, tooth_times_from_truth
from crankpress.acquire.sim.testbed import SimTestBed
from crankpress.process.coalesce import coalesce
from crankpress.process.interp import lagrange4
from crankpress.process.pipeline import LivePipeline, PipelineConfig, run
from crankpress.process.tooth_map import on_adc_time_base, origin_ticks, tooth_mark_table
from crankpress.recording import blocks as B
from crankpress.recording.info import RecordingInfo

ENGINE = {"bore_m": 0.0719, "stroke_m": 0.082, "conrod_m": 0.1375, "compression_ratio": 10.5}
TIMER_HZ = 10e6
BITS = 24  # wraps every 1.68 s
JITTER_S = 0.3e-6  # edge timing noise of a sampled pickup (a few % of a 100 kS/s sample)

# (wheel, index angle of the encoder/trigger, speed, load, seed)
RUNS = {"60-2": (ToothWheelConfig(60, 2, 78.0), 0.0, 1500.0, 20.0, 3),
        "36-1": (ToothWheelConfig(36, 1, 113.7), 1.3, 1100.0, 15.0, 4)}


def sim_config(index_deg: float) -> SimConfig:
    return SimConfig().replace(engine=ENGINE, crank_train={"j0_kg_m2": 0.09}, encoder={"index_angle_deg": index_deg})


def tooth_blocks(t_s, pos, wheel, block_s=0.1, seed=0):
    """ToothBlocks as the importer makes them from a sampled pickup: edge times (jittered)
    on the ADC's time axis, ticks of a ``BITS``-bit timer started at ADC sample 0."""
    t = np.asarray(t_s) + JITTER_S * np.random.default_rng(seed).standard_normal(len(t_s))
    k = np.floor((t - t[0]) / block_s).astype(np.int64)
    cuts = np.concatenate([[0], np.flatnonzero(np.diff(k)) + 1, [t.size]])
    return [tooth_block(t[a:b], (pos[a:b] == 0).astype(np.uint8), teeth=wheel.teeth, missing=wheel.missing,
                        timer_hz=TIMER_HZ, bits=BITS, first_tooth=int(a)) for a, b in zip(cuts[:-1], cuts[1:])]


@functools.cache
def simulated(name: str, cycles: int = 14):
    wheel, index_deg, rpm, load, seed = RUNS[name]
    bed = SimTestBed(sim_config(index_deg), speed_rpm=rpm, load_nm=load, cycles=cycles, seed=seed)
    blocks = tuple(bed.blocks())
    t, pos = tooth_times_from_truth(blocks, wheel)
    t, pos = t[t >= 0.0], pos[t >= 0.0]  # the recording starts at the trigger (ADC sample 0)
    teeth = tooth_blocks(t, pos, wheel, seed=seed)
    adc = [b for b in blocks if isinstance(b, B.AnalogBlock)]
    raw = sorted(teeth + adc, key=lambda b: b.time_s)
    return bed, blocks, raw


def tooth_config(bed, wheel, **kw) -> PipelineConfig:
    return PipelineConfig.for_recording(
        RecordingInfo.from_metadata(bed.metadata()), kind="teeth", tdc_offset_deg=wheel.first_tooth_deg, **kw)


@functools.cache
def processed(name: str):
    bed, blocks, raw = simulated(name)
    return tuple(run(coalesce(raw, 4.0), tooth_config(bed, RUNS[name][0])))


def of_type(out, cls):
    return [d for d in out if isinstance(d, cls)]


def truth_cycles(blocks):
    return [b for b in blocks if isinstance(b, B.TruthCycle)]


def matched(metrics, truth):
    """(metric, truth) pairs of the same cylinder and combustion (firing TDC within 1 ms)."""
    by_cyl = {}
    for tr in truth:
        by_cyl.setdefault(tr.cylinder, []).append(tr)
    pairs = []
    for m in metrics:
        cands = by_cyl.get(m.cylinder, [])
        tr = min(cands, key=lambda c: abs(c.time_s - m.time_s), default=None)
        if tr is not None and abs(tr.time_s - m.time_s) < 1e-3:
            pairs.append((m, tr))
    return pairs


def errors(pairs):
    """Rows: Pmax rel. error, angle of Pmax error (deg), net IMEP rel. error, firing TDC
    angle error mod 720 (deg)."""
    return np.array([[m.pmax_bar / t.pmax_bar - 1, m.theta_pmax_deg - t.theta_pmax_deg,
                      m.imep_net_bar / t.imep_net_bar - 1,
                      (m.firing_tdc_deg - t.firing_tdc_deg + 360.0) % 720.0 - 360.0] for m, t in pairs])


# ---- the crank angle <-> time map -----------------------------------------------------------
def truth_time_at(blocks, ang_deg):
    """Time (s) and speed (rad/s) at convention angles: cubic Hermite on the truth grid."""
    tk = [b for b in blocks if isinstance(b, B.TruthKinematics)]
    th = np.concatenate([b.theta0_deg + b.step_deg * np.arange(len(b)) for b in tk])
    t = np.concatenate([b.t_s for b in tk])
    om = np.concatenate([b.omega_rad_s for b in tk])
    i = np.clip(np.searchsorted(th, ang_deg, side="right") - 1, 0, th.size - 2)
    h = np.radians(th[i + 1] - th[i])
    s = (ang_deg - th[i]) / (th[i + 1] - th[i])
    ts = ((2 * s**3 - 3 * s**2 + 1) * t[i] + (s**3 - 2 * s**2 + s) * h / om[i]
          + (-2 * s**3 + 3 * s**2) * t[i + 1] + (s**3 - s**2) * h / om[i + 1])
    return ts, np.interp(ang_deg, th, om)


def map_error_deg(wheel, t_true_at, theta_range, step_deg=0.1):
    """Error of the local cubic through the tooth nodes (none in the gap), deg of crank
    angle, at a ``step_deg`` grid: (all points, points inside the gap)."""
    pitch = 360.0 / wheel.teeth
    k = np.arange(math.ceil(theta_range[0] / pitch), math.floor(theta_range[1] / pitch))
    k = k[np.mod(k, wheel.teeth) < wheel.teeth - wheel.missing]
    nodes = k * pitch
    t_nodes, _ = t_true_at(nodes)
    q = np.arange(nodes[2], nodes[-3], step_deg)
    t_q, om_q = t_true_at(q)
    err = np.degrees((lagrange4(nodes, t_nodes, q) - t_q) * om_q)
    gap_first = nodes[np.mod(k, wheel.teeth) == 0]
    in_gap = np.zeros(q.size, bool)
    for g in gap_first:
        in_gap |= (q > g - (wheel.missing + 1) * pitch) & (q < g)
    return err, err[in_gap]


def ramp_time_at(w0_rad_s, a_rad_s2, amps):
    """Closed-form crank motion: mean speed ramping at ``a``, orders ``(o, amplitude rad)``
    of the mean angle on top; returns t(theta) (Newton) and the speed."""
    def theta(t):
        m = w0_rad_s * t + 0.5 * a_rad_s2 * t * t
        return m + sum(A * np.sin(o * m + 0.7 * o) for o, A in amps)

    def omega(t):
        m = w0_rad_s * t + 0.5 * a_rad_s2 * t * t
        return (w0_rad_s + a_rad_s2 * t) * (1 + sum(A * o * np.cos(o * m + 0.7 * o) for o, A in amps))

    def t_at(ang_deg):
        ang = np.radians(ang_deg)
        t = (np.sqrt(w0_rad_s**2 + 2 * a_rad_s2 * ang) - w0_rad_s) / a_rad_s2 if a_rad_s2 else ang / w0_rad_s
        for _ in range(40):
            t = t - (theta(t) - ang) / omega(t)
        return t, omega(t)
    return t_at


RPM = math.pi / 30.0
FLUCTUATION = ((1.5, 0.033), (3.0, 0.004), (4.5, 0.001))  # +-5 % speed, 3-cylinder firing orders


@pytest.mark.parametrize("teeth, missing, steady_max, ramp_max", [(60, 2, 0.002, 0.005), (36, 1, 0.008, 0.01)])
@pytest.mark.slow
def test_tooth_map_is_accurate_across_the_gap_at_steady_speed_and_in_a_ramp(teeth, missing, steady_max, ramp_max):
    """The local cubic through the teeth (none in the gap) gives the time of every angle to
    a few thousandths of a degree; linear interpolation would be 30x worse."""
    wheel = ToothWheelConfig(teeth, missing, 0.0)
    _, blocks, _ = simulated("60-2")
    err, gap = map_error_deg(wheel, lambda a: truth_time_at(blocks, a + 78.0), (400.0, 720.0 * 12), 0.25)
    assert np.abs(err).max() < steady_max and np.abs(gap).max() < steady_max
    assert np.abs(gap).max() > 3 * np.abs(err).mean()  # the gap's stencil is the worst
    ramp = ramp_time_at(1000 * RPM, 2000 * RPM, FLUCTUATION)  # 1000 -> 3000 rpm in 2 s
    err, gap = map_error_deg(wheel, ramp, (0.0, 360.0 * 65), 0.25)
    assert np.abs(err).max() < ramp_max and np.abs(gap).max() < ramp_max


def test_adc_time_base_and_frame_of_the_tooth_map():
    """Tooth ticks are moved to ADC sample 0 (flagged rows untouched); tooth angles count from
    the firing TDC (offset mod 360)."""
    from crankpress.process.revolutions import Revolutions

    marks = np.array([[10, 20, 30], [-1, -1, -1]], np.int64)
    revs = Revolutions(np.array([0, 1]), np.array([10, 40]), np.array([40, -1]), marks,
                       np.array([True, False]), np.array([3, 2]), ((1, "lost"),))
    moved = on_adc_time_base(revs, origin_ticks(0.25, 1000.0))
    assert moved.mark_ticks.tolist() == [[260, 270, 280], [-1, -1, -1]]
    assert moved.start_ticks.tolist() == [260, 290] and moved.end_ticks.tolist() == [290, -1]
    table = tooth_mark_table(None, 36, 1, -10.0)
    assert table.ppr == 35 and table.mark_deg[0] == 350.0 and table.mark_deg[1] == 360.0
    with pytest.raises(ValueError, match="tooth calibration has 58 teeth"):
        from crankpress.process.tooth_calibration import ToothCalibration
        tooth_mark_table(ToothCalibration.nominal(60, 2), 36, 1, 0.0)
    with pytest.raises(ValueError, match="tdc_offset_deg"):
        PipelineConfig(kind="teeth", tdc_offset_deg=float("nan"))


# ---- pressure through the tooth path ---------------------------------------------------------
@pytest.mark.parametrize("name", ["60-2", "36-1"])
def test_tooth_path_cycle_figures_match_truth(name):
    """Pmax, its angle and net IMEP of every complete cylinder cycle against the truth."""
    _, blocks, _ = simulated(name)
    out = processed(name)
    pairs = matched(of_type(out, B.CycleMetrics), truth_cycles(blocks))
    assert len(pairs) == len(of_type(out, B.CycleMetrics)) >= 3 * 11
    e = errors(pairs)
    assert np.abs(e[:, 3]).max() < 1e-9  # the firing TDC found (convention frame)
    assert np.abs(e[:, 0]).max() < 0.005  # Pmax within 0.5 %
    assert np.abs(e[:, 1]).max() < 0.3  # angle of Pmax within 0.3 deg
    assert np.abs(e[:, 2]).max() < 0.01  # net IMEP within 1 %
    assert not [m for m in of_type(out, B.Marker) if m.kind == "excluded_revolution"]


def test_tooth_path_kinematics_and_pressure_share_the_convention_frame():
    """Every Kinematics sample's angle is the true crank angle at its time (mod 720)."""
    _, blocks, _ = simulated("60-2")
    out = processed("60-2")
    kin = of_type(out, B.Kinematics)
    assert kin and {k.frame_offset_deg for k in kin} <= {0.0, 360.0} and {k.step_deg for k in kin} == {6.0}
    tk = [b for b in blocks if isinstance(b, B.TruthKinematics)]
    th = np.concatenate([b.theta0_deg + b.step_deg * np.arange(len(b)) for b in tk])
    tt = np.concatenate([b.t_s for b in tk])
    for k in kin:
        theta = (k.first_index + np.arange(len(k))) * k.step_deg + k.frame_offset_deg
        true = np.interp(k.t_s, tt, th)
        assert np.abs((theta - true + 360.0) % 720.0 - 360.0).max() < 0.02
    cp = of_type(out, B.CylinderPressure)
    assert len(cp) >= 10
    tp = [b for b in blocks if isinstance(b, B.TruthPressure)]
    p_true = np.concatenate([b.pressure_bar for b in tp]).astype(np.float64)
    for c in cp:  # the pegged pressures are the true ones at the true angles (noise + 1 deg FIR)
        shift = 720.0 * round((np.interp(c.time_s, tt, th) - c.theta0_deg) / 720.0)
        idx = np.round(c.theta0_deg + shift + c.step_deg * np.arange(len(c.pressure_bar)) - tp[0].theta0_deg)
        assert np.abs(c.pressure_bar - p_true[idx.astype(int)]).max() < 0.1


def test_tooth_path_agrees_with_the_encoder_path_on_the_same_run():
    _, blocks, raw = simulated("60-2")
    bed = simulated("60-2")[0]
    enc = [b for b in blocks if isinstance(b, (B.CounterBlock, B.AnalogBlock))]
    enc_out = list(run(coalesce(enc, 4.0), PipelineConfig.for_recording(
        RecordingInfo.from_metadata(bed.metadata()), kind="encoder")))
    pairs = matched(of_type(processed("60-2"), B.CycleMetrics), [
        B.TruthCycle(m.cycle, m.cylinder, m.firing_tdc_deg, m.pmax_bar, m.theta_pmax_deg, m.imep_net_bar,
                     m.imep_gross_bar, m.pmep_bar, 0.0, 0.0, 0.0, m.time_s)
        for m in of_type(enc_out, B.CycleMetrics)])
    assert len(pairs) >= 3 * 11
    e = errors(pairs)
    # measured: 0.016 %, 0.046 deg, 0.058 %
    assert np.abs(e[:, 0]).max() < 0.001 and np.abs(e[:, 1]).max() < 0.15 and np.abs(e[:, 2]).max() < 0.003
    assert np.abs(e[:, 3]).max() < 1e-9


def test_tooth_calibration_removes_wheel_errors_from_the_pressure_angles():
    """A wheel with 0.2 deg RMS tooth errors (run-out + scatter): nominal tooth angles move
    the angle of Pmax by up to ~0.17 deg; the wheel's tooth angles take it back to the
    perfect wheel's error. (With a calibration the frame's 0 is the mean tooth position, so
    the offset is the true one plus the pattern's mean.)"""
    from helpers.teeth import tooth_times, wheel_pattern_deg

    from crankpress.process.tooth_calibration import ToothCalibration

    bed, blocks, _ = simulated("60-2")
    wheel = RUNS["60-2"][0]
    pattern = wheel_pattern_deg(rms_deg=0.2)
    t, pos = tooth_times(blocks, pattern, wheel)
    keep = t >= 0.0
    raw = sorted(tooth_blocks(t[keep], pos[keep], wheel) + [b for b in blocks if isinstance(b, B.AnalogBlock)],
                 key=lambda b: b.time_s)
    cal = ToothCalibration(np.arange(58) * 6.0 + pattern - pattern.mean(), 60, 2, "coast_down", source="the pattern")
    nominal = tooth_config(bed, wheel)
    learned = PipelineConfig.for_recording(RecordingInfo.from_metadata(bed.metadata()), kind="teeth", calibration=cal,
                                           tdc_offset_deg=wheel.first_tooth_deg + pattern.mean())
    e_nom, e_cal = (errors(matched(of_type(run(coalesce(raw, 4.0), c), B.CycleMetrics), truth_cycles(blocks)))
                    for c in (nominal, learned))
    assert len(e_nom) == len(e_cal) >= 3 * 11
    assert np.abs(e_nom[:, 1]).max() > 0.1 and np.abs(e_nom[:, 2]).max() > 0.004  # measured 0.17 deg, 0.67 %
    assert np.abs(e_cal[:, 1]).max() < 0.06 and np.abs(e_cal[:, 2]).max() < 0.003  # measured 0.042 deg, 0.14 %


def _same(a, b):
    assert type(a) is type(b)
    for f in a.__dataclass_fields__:
        x, y = getattr(a, f), getattr(b, f)
        if isinstance(x, np.ndarray):
            assert x.tobytes() == y.tobytes(), f
        else:
            assert x == y or (x != x and y != y), f


def test_chunk_size_invariance_and_live_pipeline():
    """Coalesced 4 s runs, the raw 0.1 s blocks pulled (`run`) and pushed (`LivePipeline`):
    the same derived blocks, bit for bit (cylinder cycles may come in another order)."""
    bed, _, raw = simulated("36-1")
    cfg = tooth_config(bed, RUNS["36-1"][0])
    ref = processed("36-1")
    pulled = list(run(raw, cfg))
    pushed = []
    live = LivePipeline(cfg, sinks=[pushed.append])
    for b in raw:
        live(b)
    live.finish()
    for got in (pulled, pushed):
        for cls in (B.Kinematics, B.CylinderPressure, B.MergedPressure, B.CycleMetrics):
            a, b = (sorted(of_type(x, cls), key=_order) for x in (got, ref))
            assert len(a) == len(b) > 0
            for x, y in zip(a, b):
                _same(x, y)
    assert live.counts["CycleMetrics"] == len(of_type(ref, B.CycleMetrics))


def test_unknown_tdc_offset_stays_in_the_wheel_frame_and_costs_the_angle():
    """Without the reference tooth's angle the figures are those of the wrong TDC (the
    frame is the wheel's); the angle of Pmax is off by about the offset."""
    bed, blocks, raw = simulated("60-2")
    cfg = PipelineConfig.for_recording(RecordingInfo.from_metadata(bed.metadata()), kind="teeth", tdc_offset_deg=None)
    out = list(run(coalesce(raw, 4.0), cfg))
    kin = of_type(out, B.Kinematics)
    assert kin
    # the wheel frame: grid angle 0 falls on a tooth 0 (78 deg after a TDC of cylinder 1)
    tk = [b for b in blocks if isinstance(b, B.TruthKinematics)]
    th = np.concatenate([b.theta0_deg + b.step_deg * np.arange(len(b)) for b in tk])
    tt = np.concatenate([b.t_s for b in tk])
    k = kin[0]
    theta = (k.first_index + np.arange(len(k))) * k.step_deg
    true = np.interp(k.t_s, tt, th)
    assert np.abs((true - theta - 78.0 + 180.0) % 360.0 - 180.0).max() < 0.02
    # tooth 0 taken as TDC: Pmax comes 78 deg early (the truth's is ~15 deg after TDC), IMEP is nonsense
    truth_angle = np.mean([t.theta_pmax_deg for t in truth_cycles(blocks)])
    metrics = of_type(out, B.CycleMetrics)
    assert metrics and all(abs(m.theta_pmax_deg - (truth_angle - 78.0)) < 5.0 for m in metrics)
    assert all(m.imep_net_bar < 0 for m in metrics)


def _order(d):
    return d.time_s, getattr(d, "cylinder", 0)


def test_process_cli_writes_cycles_of_a_tooth_recording(tmp_path, capsys):
    """`crankpress process` on a raw recording of teeth + ADC: the derived topics of the
    chain, in the convention frame given the engine metadata's ``tdc_offset_deg``."""
    from crankpress.cli import main
    from crankpress.recording.reader import open_recording
    from crankpress.recording.recorder import Recorder

    bed, _, raw = simulated("60-2")
    meta = {k: v for k, v in bed.metadata().items() if k in ("engine", "sensors", "test_point")}
    meta["engine"] = {**meta["engine"], "tdc_offset_deg": RUNS["60-2"][0].first_tooth_deg}
    src = tmp_path / "wheel.mcap"
    with Recorder(src, meta) as rec:
        for b in raw:
            rec.write(b)
    assert main(["process", str(src), "-o", str(tmp_path / "p.mcap"), "-q"]) == 0
    assert "tdc_offset_deg" not in capsys.readouterr().out  # no wheel-frame warning
    out = open_recording(tmp_path / "p.mcap")
    assert out.metadata["provenance"]["frame"].startswith("convention")
    assert out.metadata["provenance"]["tdc_offset_deg"] == 78.0
    ref = processed("60-2")
    for topic, cls in (("/derived/pressure", B.CylinderPressure), ("/derived/merged", B.MergedPressure),
                       ("/derived/cycles", B.CycleMetrics)):
        got = [d for d in out.blocks(topic) if isinstance(d, cls)]
        want = of_type(ref, cls)
        assert len(got) == len(want) > 0, topic
        for x, y in zip(sorted(got, key=_order), sorted(want, key=_order)):
            if cls is B.CycleMetrics:
                assert (x.pmax_bar, x.theta_pmax_deg, x.imep_net_bar) == (y.pmax_bar, y.theta_pmax_deg, y.imep_net_bar)
            else:
                assert x.theta0_deg == y.theta0_deg and np.array_equal(x.pressure_bar, y.pressure_bar)


def pickup_signal(blocks, wheel, sample_rate_hz, noise, seed=0):
    """A sampled tooth-wheel pickup: ``sin`` of the tooth phase (rising through 0 at every
    tooth), held low across the gap, plus white noise; at the ADC's sample times."""
    tk = [b for b in blocks if isinstance(b, B.TruthKinematics)]
    th = np.concatenate([b.theta0_deg + b.step_deg * np.arange(len(b)) for b in tk])
    tt = np.concatenate([b.t_s for b in tk])
    om = np.degrees(np.concatenate([b.omega_rad_s for b in tk]))
    n = sum(len(b) for b in blocks if isinstance(b, B.AnalogBlock))
    t = np.arange(n) / sample_rate_hz
    j = np.clip(np.searchsorted(tt, t, side="right") - 1, 0, tt.size - 2)
    h = tt[j + 1] - tt[j]
    u = (t - tt[j]) / h  # cubic Hermite of theta(t), d theta / dt = omega
    theta = ((2 * u**3 - 3 * u**2 + 1) * th[j] + (u**3 - 2 * u**2 + u) * h * om[j]
             + (-2 * u**3 + 3 * u**2) * th[j + 1] + (u**3 - u**2) * h * om[j + 1])
    phase = (theta - wheel.first_tooth_deg) * wheel.teeth / 360.0
    v = np.sin(2 * np.pi * phase)
    psi = np.mod(phase, wheel.teeth)
    v[(psi >= wheel.teeth - wheel.missing - 0.25) & (psi < wheel.teeth - 0.25)] = -1.0
    return v + noise * np.random.default_rng(seed).standard_normal(n)


def test_imported_pickup_and_pressure_process_into_cycles():
    """A sampled 60-2 pickup beside the pressure channels, through the importer's block
    builder (edges from the samples, ToothBlocks on the ADC's time axis): cycles match the truth."""
    from crankpress.acquire.import_map import ImportMap, build_blocks

    bed, blocks, _ = simulated("60-2")
    wheel = RUNS["60-2"][0]
    adc = [b for b in blocks if isinstance(b, B.AnalogBlock)]
    fs = adc[0].sample_rate_hz
    codes = np.concatenate([b.codes for b in adc])
    columns = {ch.name: codes[:, i] for i, ch in enumerate(adc[0].channels)}
    columns["pickup"] = pickup_signal(blocks, wheel, fs, noise=0.01)
    analog = {ch.name: {"channel": ch.name, "unit": ch.unit, "volts_per_code": ch.volts_per_code,
                        "volts_offset": ch.volts_offset, "unit_per_volt": ch.unit_per_volt,
                        "unit_offset": ch.unit_offset} for ch in adc[0].channels}
    mapping = ImportMap(analog={"sample_rate_hz": fs}, analog_channels=analog,
                        sampled={"crank": {"channel": "pickup", "low": -0.5, "high": 0.5, "teeth": 60, "missing": 2,
                                           "sample_rate_hz": fs}})
    raw = build_blocks(mapping, lambda where, t: (columns[t["channel"]], {}, fs))
    assert {type(b) for b in raw} == {B.ToothBlock, B.AnalogBlock}
    out = list(run(coalesce(raw, 4.0), tooth_config(bed, wheel)))
    assert not [m for m in of_type(out, B.Marker) if m.kind == "excluded_revolution"]
    pairs = matched(of_type(out, B.CycleMetrics), truth_cycles(blocks))
    assert len(pairs) == len(of_type(out, B.CycleMetrics)) >= 3 * 11
    e = errors(pairs)
    assert np.abs(e[:, 3]).max() < 1e-9
    assert np.abs(e[:, 0]).max() < 0.005 and np.abs(e[:, 1]).max() < 0.3 and np.abs(e[:, 2]).max() < 0.01


def report():
    print("tooth map error (local cubic; max |error|, deg of crank angle; all / inside the gap)")
    _, blocks, _ = simulated("60-2")
    for teeth, missing in ((60, 2), (36, 1)):
        wheel = ToothWheelConfig(teeth, missing, 0.0)
        cases = [("simulator, 1500 rpm 20 Nm", lambda a: truth_time_at(blocks, a + 78.0), (400.0, 720.0 * 12)),
                 ("800 rpm, +-12 % speed", ramp_time_at(800 * RPM, 0.0, ((1.5, 0.08), (3.0, 0.01), (4.5, 0.003))),
                  (0.0, 360.0 * 40)),
                 ("ramp 1000->3000 rpm in 2 s", ramp_time_at(1000 * RPM, 2000 * RPM, FLUCTUATION), (0.0, 360.0 * 65))]
        for label, f, rng in cases:
            err, gap = map_error_deg(wheel, f, rng)
            lin = map_error_deg_linear(wheel, f, rng)
            print(f"  {teeth}-{missing} {label:28s} cubic {np.abs(err).max():.4f} / {np.abs(gap).max():.4f}"
                  f"   linear {lin:.4f}")
    print("cycle figures vs truth (max |error|): Pmax %, angle of Pmax deg, net IMEP %")
    for name in RUNS:
        _, blocks, _ = simulated(name)
        e = errors(matched(of_type(processed(name), B.CycleMetrics), truth_cycles(blocks)))
        print(f"  {name}: n={len(e)}  Pmax {100 * np.abs(e[:, 0]).max():.3f} %"
              f"  angle {np.abs(e[:, 1]).max():.3f} deg (mean {e[:, 1].mean():+.3f})"
              f"  IMEP {100 * np.abs(e[:, 2]).max():.3f} % (mean {100 * e[:, 2].mean():+.3f})")


def map_error_deg_linear(wheel, t_true_at, theta_range, step_deg=0.1):
    pitch = 360.0 / wheel.teeth
    k = np.arange(math.ceil(theta_range[0] / pitch), math.floor(theta_range[1] / pitch))
    nodes = k[np.mod(k, wheel.teeth) < wheel.teeth - wheel.missing] * pitch
    t_nodes, _ = t_true_at(nodes)
    q = np.arange(nodes[2], nodes[-3], step_deg)
    t_q, om_q = t_true_at(q)
    return float(np.abs(np.degrees((np.interp(q, nodes, t_nodes) - t_q) * om_q)).max())


if __name__ == "__main__":
    report()
