"""The processing stages composed for the tests of one stage, and simulated inputs."""

from __future__ import annotations

import functools

import numpy as np

from crankpress.acquire.sim.testbed import SimTestBed
from crankpress.process.calibration import calibrate_from_blocks
from crankpress.process.coalesce import AnalogRun
from crankpress.process.cycles import cycles_flush, cycles_init, cycles_step
from crankpress.process.edges import EdgeState, edges_step
from crankpress.process.pressure import (
    PressureConfig,
    pressure_init,
    pressure_step,
)
from crankpress.process.revolutions import RevolutionState, revolutions_step
from crankpress.recording.blocks import AnalogBlock, CounterBlock, TruthCycle


@functools.cache
def calibration():
    return calibrate_from_blocks([b for b in SimTestBed(mode="coast_down").blocks()
                                  if isinstance(b, CounterBlock)])


def split_blocks(blocks, seed, max_samples=100_000, max_edges=5_000):
    """Re-split counter and analogue blocks at random (log-uniform) sizes, time-ordered."""
    rng = np.random.default_rng(seed)
    out = []
    for b in blocks:
        n = len(b) if isinstance(b, (CounterBlock, AnalogBlock)) else 0
        if not n:
            continue
        top = max_samples if isinstance(b, AnalogBlock) else max_edges
        i = 0
        while i < n:
            m = int(np.exp(rng.uniform(0.0, np.log(top))))
            j = min(n, i + max(m, 1))
            if isinstance(b, AnalogBlock):
                fs = b.sample_rate_hz
                out.append(AnalogBlock(b.channels, fs, b.first_sample + i, b.codes[i:j],
                                       (b.first_sample + i) / fs))
            else:
                out.append(CounterBlock(b.channel, b.kind, b.timebase_hz, b.bits,
                                        b.first_edge + i, b.ticks[i:j],
                                        float(b.time_s if i == 0 else b.time_s + 1e-9 * i)))
            i = j
    # keep each stream in order; interleave them pseudo-randomly
    streams = {}
    for b in out:
        key = b.channel if isinstance(b, CounterBlock) else "adc"
        streams.setdefault(key, []).append(b)
    merged = [streams["rev"].pop(0)]
    keys = list(streams)
    while any(streams.values()):
        k = keys[int(rng.integers(len(keys)))]
        if streams[k]:
            merged.append(streams[k].pop(0))
    return merged


def iter_cycle_outputs(blocks, calibration=None, pressure_config=None, cycles_config=None):
    """The stages edges -> revolutions -> pressure -> cycles composed, for tests of the
    cycles stage: the :class:`~crankpress.process.cycles.CyclesOut` of every step, the last
    that of :func:`cycles_flush` (the chain itself, with kinematics and metrics, is
    :func:`crankpress.process.pipeline.run`)."""
    pcfg = pressure_config if pressure_config is not None else PressureConfig()
    ps = pressure_init(calibration, pcfg)
    cs = cycles_init(cycles_config, pcfg.fine_step_deg, pcfg.grid_step_deg)
    es, rs = EdgeState(), RevolutionState()
    for b in blocks:
        if isinstance(b, CounterBlock):
            es, e = edges_step(es, b)
            rs, item = revolutions_step(rs, e)
            if not len(item):
                continue
        elif isinstance(b, (AnalogBlock, AnalogRun)):
            item = b
        else:
            continue
        ps, pout = pressure_step(ps, item)
        if pout.fine:
            cs, out = cycles_step(cs, pout)
            yield out
    yield cycles_flush(cs)[1]


def process_blocks(blocks, calibration=None, pressure_config=None, cycles_config=None):
    """(cylinder cycles, engine cycles, skipped) collected from :func:`iter_cycle_outputs`."""
    ccs, ecs, skipped = [], [], []
    for out in iter_cycle_outputs(blocks, calibration, pressure_config, cycles_config):
        ccs.extend(out.cylinder_cycles), ecs.extend(out.engine_cycles), skipped.extend(out.skipped)
    return ccs, ecs, skipped


@functools.cache
def processed(seed=0, cycles=40, speed_rpm=1000.0, load_nm=10.0):
    tb = SimTestBed(speed_rpm=speed_rpm, load_nm=load_nm, cycles=cycles, seed=seed)
    blocks = tuple(tb.blocks())
    ccs, ecs, skipped = process_blocks(blocks, calibration())
    truth = {(b.cycle, b.cylinder): b for b in blocks if isinstance(b, TruthCycle)}
    return blocks, tb.metadata(), ccs, ecs, skipped, truth


def _glitch(blocks, at_s):
    """Displace one fine-track edge near ``at_s`` (the revolution gets flagged)."""
    out, done = [], False
    for b in blocks:
        if not done and isinstance(b, CounterBlock) and b.channel == "deg" and b.time_s > at_s:
            ticks = b.ticks.copy()
            ticks[len(ticks) // 2] += np.uint32(6000)
            b = CounterBlock(b.channel, b.kind, b.timebase_hz, b.bits, b.first_edge, ticks, b.time_s)
            done = True
        out.append(b)
    return out


def recorded_points(tmp, cfg, points, *, cycles: int, seed: int) -> list:
    """The CycleSets of the simulated test points ``points`` ((rpm, N m), ...) of configuration ``cfg``, each
    recorded (``cycles`` engine cycles, simulator seed ``seed + i``) and processed with the simulated
    encoder's calibration into the folder ``tmp``, as ``crankpress record`` and ``process`` do."""
    from crankpress.acquire.capture import record
    from crankpress.process.dataset import load_cycles
    from crankpress.process.offline import process_recording

    cal, sets = calibration(), []
    for i, (rpm, nm) in enumerate(points):
        raw, der = tmp / f"{rpm}_{nm}.mcap", tmp / f"{rpm}_{nm}_p.mcap"
        record(SimTestBed(cfg, speed_rpm=float(rpm), load_nm=float(nm), cycles=cycles, seed=seed + i), raw,
               progress=False)
        process_recording(raw, der, calibration=cal, progress=False)
        sets.append(load_cycles(der))
    return sets
