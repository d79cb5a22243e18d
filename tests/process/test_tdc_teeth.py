"""The TDC offset from the pressure on a tooth wheel: the offset is where tooth 0 (the first tooth after the
reference gap) lies after the firing TDC of cylinder 1 (docs/engine.md), found by `crankpress process` from
fired or motored cycles, on 60-2, 36-1 and 36-2-1 wheels, recordings that state neither the offset nor their
mode."""

import re

import numpy as np
import pytest

from crankpress.acquire.sampled_edges import tooth_block
from crankpress.acquire.sim.config import SimConfig
from crankpress.acquire.sim.ecu import ToothWheelConfig, tooth_times_from_truth
from crankpress.acquire.sim.testbed import SimTestBed
from crankpress.cli import main
from crankpress.recording import blocks as B
from crankpress.recording.reader import open_recording
from crankpress.recording.recorder import Recorder

#: Three cylinders, 999 cc, compression ratio 10.5 (not the simulator's default engine).
OTHER = {"engine": {"bore_m": 0.0719, "stroke_m": 0.082, "conrod_m": 0.1375, "compression_ratio": 10.5,
                    "n_cylinders": 3}, "crank_train": {"j0_kg_m2": 0.09}}
#: Four cylinders, firing order 1-3-4-2, CR 11.5, every cylinder indicated.
FOUR = {"engine": {"bore_m": 0.082, "stroke_m": 0.0755, "conrod_m": 0.144, "compression_ratio": 11.5,
                   "n_cylinders": 4, "firing_tdc_deg": (0.0, 540.0, 180.0, 360.0)}, "crank_train": {"j0_kg_m2": 0.12},
        "adc": {"channels": ("p_cyl1", "p_cyl2", "p_cyl3", "p_cyl4")}}
#: name -> (tooth 0 after firing TDC (the offset), wheel, recording kind, speed, load, simulator overrides, motored)
CASES = {"f60": (-1.5, "60-2", "can_frames", 1200.0, 15.0, {}, False),
         "f3621": (0.7, "36-2-1", "sampled_wheel", 2000.0, 30.0, OTHER, False),
         "f36": (20.0, "36-1", "can_frames", 1500.0, 8.0, OTHER, False),
         "m60": (20.0, "60-2", "sampled_wheel", 1500.0, 0.0, OTHER, True),
         # the gap far from TDC (as on most wheels): the processing's pegging in the wheel frame lies in
         # combustion, and every cycle was rejected ("combustion too early") before the fired fit pegged
         # each cycle again where its peaks put the TDC
         "f60far": (150.0, "60-2", "can_frames", 1400.0, 20.0, {}, False),
         "f3621far": (-100.0, "36-2-1", "sampled_wheel", 2200.0, 25.0, OTHER, False),
         "m3621far": (115.0, "36-2-1", "sampled_wheel", 1300.0, 0.0, OTHER, True),
         # a four-cylinder: the first estimate, on cylinder-cycles pegged again about their own rough TDC, was
         # 0.47 deg early (spread 1.1 deg) before the record was processed again in the frame its peaks give
         "f3621four": (78.0, "36-2-1", "sampled_wheel", 1000.0, 10.0, FOUR, False)}
TIMER_HZ = 10e6


def write_tooth_recording(path, first_tooth_deg, pattern, kind, rpm, load, over, motored, seed=3, cycles=12):
    """The simulator's run as a tooth-wheel recording: the wheel's tooth times (10 MHz, 24-bit timer, blocks
    of 0.1 s, gap flags as the wheel's sync events) and the ADC blocks, with the engine but no encoder,
    index angle or mode in the metadata (``truth``: the simulator's mean net IMEP)."""
    cfg = SimConfig().replace(adc={"sample_rate_hz": 25e3, **over.get("adc", {})},
                              **{k: v for k, v in over.items() if k != "adc"})
    if motored:
        cfg = cfg.replace(combustion={"motored": True})
    bed = SimTestBed(cfg, speed_rpm=rpm, load_nm=load, cycles=cycles, seed=seed)
    blocks = list(bed.blocks())
    wheel_cfg = ToothWheelConfig(pattern=pattern, first_tooth_deg=first_tooth_deg)
    t, tooth = tooth_times_from_truth(blocks, wheel_cfg)
    t, tooth = t[t >= 0.0], tooth[t >= 0.0]
    wheel = wheel_cfg.wheel
    event = wheel.sync_tables.event[tooth].astype(np.uint8)
    k = np.floor(t / 0.1).astype(np.int64)
    cuts = np.concatenate([[0], np.flatnonzero(np.diff(k)) + 1, [t.size]])
    teeth = [tooth_block(t[a:b], event[a:b], wheel=wheel, timer_hz=TIMER_HZ, bits=24, first_tooth=int(a))
             for a, b in zip(cuts[:-1], cuts[1:])]
    md = bed.metadata()
    del md["sensors"]["encoder"], md["sensors"]["counters"], md["test_point"]["mode"]
    md["source"] = {"name": "test", "kind": kind}
    truth = [b.imep_net_bar for b in blocks if isinstance(b, B.TruthCycle)]
    md["truth"] = {"imep_net_bar": float(np.mean(truth))}  # the simulator's mean net IMEP (the test's check)
    with Recorder(path, md) as rec:
        for b in sorted(teeth + [b for b in blocks if isinstance(b, B.AnalogBlock)], key=lambda b: b.time_s):
            rec.write(b)


@pytest.fixture(scope="module")
def recordings(tmp_path_factory):
    d = tmp_path_factory.mktemp("tdc_teeth")
    for name, case in CASES.items():
        write_tooth_recording(d / f"{name}.mcap", *case)
    return d


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(CASES))
def test_process_estimates_the_tooth_offset(recordings, name, capsys):
    phi, pattern, _, _, _, _, motored = CASES[name]
    raw = recordings / f"{name}.mcap"
    assert main(["process", str(raw), "-o", str(recordings / f"{name}_p.mcap"), "-q"]) == 0
    out = " ".join(capsys.readouterr().out.split())  # the summary wraps its long lines
    kind = "motored" if motored else "fired"
    m = re.search(rf"estimated from (\d+) {kind} cylinder-cycles.*?tdc_offset_deg = ([-+0-9.]+) deg .*?spread "
                  r"([0-9.]+) deg", out)
    assert m, out
    est, spread = float(m.group(2)), float(m.group(3))
    print(f"{name} ({pattern}, {kind}): truth {phi:+.2f}, estimate {est:+.2f}, spread {spread:.2f} deg "
          f"over {m.group(1)} cylinder-cycles")
    assert abs(est - phi) < 0.5 and spread < 1.0
    rec = open_recording(recordings / f"{name}_p.mcap")
    cyc = [b for b in rec.blocks("/derived/cycles") if isinstance(b, B.CycleMetrics)]
    assert len(cyc) >= 20 and not any(b.flags for b in cyc)
    truth = open_recording(raw).metadata["truth"]["imep_net_bar"]
    assert abs(np.mean([b.imep_net_bar for b in cyc]) - truth) < 0.03 * abs(truth) + 0.02
