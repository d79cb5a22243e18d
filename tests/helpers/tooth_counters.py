"""A production crank wheel latched by a DAQ counter: the simulator's tooth times as counter ticks
(edge timestamps or periods) beside its ADC codes, written as TDMS (npTDMS), MDF4 (asammdf) and CSV
files, with their ``[counters.crank]`` mapping (docs/importing.md, "Tooth wheels as counter ticks")."""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from crankpress.acquire.sim.config import SimConfig
from crankpress.acquire.sim.teeth_source import CAPTURE_TIMER_HZ, SimTeethSource
from crankpress.acquire.sim.testbed import SimTestBed
from crankpress.recording.blocks import AnalogBlock, ToothBlock, TruthCycle, TruthKinematics

TIMEBASE_HZ = CAPTURE_TIMER_HZ  # the counter's timebase: the simulated capture board's 80 MHz timer
ADC_NAMES = {"p_cyl1": "Cylinder 1", "p_cyl2": "Cylinder 2", "p_cyl3": "Cylinder 3", "p_cyl4": "Cylinder 4",
             "p_cyl5": "Cylinder 5", "p_cyl6": "Cylinder 6", "p_man": "MAP"}

#: Engines other than the simulator's default (three cylinders): (config, firing order, geometry).
FOUR = (SimConfig().replace(engine={"n_cylinders": 4, "firing_tdc_deg": (0.0, 540.0, 180.0, 360.0)},
                            adc={"channels": ("p_cyl1", "p_cyl2", "p_cyl3", "p_cyl4", "p_man"),
                                 "sample_rate_hz": 20e3}), [1, 3, 4, 2])
SIX = (SimConfig().replace(engine={"n_cylinders": 6, "firing_tdc_deg": (0.0, 480.0, 240.0, 600.0, 120.0, 360.0)},
                           adc={"channels": ("p_cyl1", "p_cyl2", "p_cyl3", "p_cyl4", "p_cyl5", "p_cyl6", "p_man"),
                                "sample_rate_hz": 25e3}), [1, 5, 3, 6, 2, 4])
ENGINES = {"four": FOUR, "six": SIX}


@dataclass(frozen=True)
class Run:
    """A simulated run on a tooth wheel: its tooth ticks since the ADC's sample 0, ADC codes, truth."""

    pattern: str
    ticks: np.ndarray  # int64: 80 MHz ticks of each tooth edge since ADC sample 0 (the trigger)
    teeth: tuple  # the simulator's ToothBlocks
    codes: np.ndarray  # (n, channels) int16
    channels: tuple  # AnalogChannel of each column
    sample_rate_hz: float
    truth_cycles: tuple  # TruthCycle
    truth: tuple  # (theta_deg, t_s, omega_rad_s) of the truth grid
    engine_toml: str


@functools.cache
def simulate(pattern: str, engine: str = "four", *, rpm: float = 2600.0, load_nm: float = 20.0, cycles: int = 10,
             seed: int = 3, first_tooth_deg: float = 41.0) -> Run:
    cfg, order = ENGINES[engine]
    src = SimTeethSource(SimTestBed(cfg, speed_rpm=rpm, load_nm=load_nm, cycles=cycles, seed=seed),
                         crank_wheel=pattern, first_tooth_deg=first_tooth_deg)
    blocks = list(src.blocks())
    teeth = tuple(b for b in blocks if isinstance(b, ToothBlock))
    raw = np.concatenate([b.ticks for b in teeth]).astype(np.int64)
    ticks = raw[0] + np.concatenate([[0], np.cumsum(np.mod(np.diff(raw), 1 << 32))])
    adc = [b for b in blocks if isinstance(b, AnalogBlock)]
    tk = [b for b in blocks if isinstance(b, TruthKinematics)]
    truth = (np.concatenate([b.theta0_deg + b.step_deg * np.arange(len(b)) for b in tk]),
             np.concatenate([b.t_s for b in tk]), np.concatenate([b.omega_rad_s for b in tk]))
    geo = src.metadata()["engine"]
    toml = (f"[engine]\ncylinders = {geo['n_cylinders']}\nfiring_order = {order}\n"
            f"bore_mm = {geo['bore_m'] * 1e3!r}\nstroke_mm = {geo['stroke_m'] * 1e3!r}\n"
            f"conrod_mm = {geo['conrod_m'] * 1e3!r}\ncompression_ratio = {geo['compression_ratio']!r}\n"
            f"tdc_offset_deg = {first_tooth_deg!r}\n")
    return Run(pattern, ticks, teeth, np.concatenate([b.codes for b in adc]), adc[0].channels,
               adc[0].sample_rate_hz, tuple(b for b in blocks if isinstance(b, TruthCycle)), truth, toml)


def latched(ticks: np.ndarray, trigger_ticks: int, bits: int = 32) -> np.ndarray:
    """The values a free-running ``bits``-bit counter latches at the edges ``ticks`` (since the
    trigger) when it read ``trigger_ticks`` at the trigger."""
    return ((np.asarray(ticks, np.int64) + trigger_ticks) % (1 << bits)).astype(np.uint32)


def adc_props(ch, fs: float) -> dict:
    return {"volts_per_code": ch.volts_per_code, "volts_offset": ch.volts_offset, "unit_per_volt": ch.unit_per_volt,
            "unit_offset": ch.unit_offset, "unit_string": ch.unit, "wf_increment": 1.0 / fs}


def write_tdms(path, run: Run, crank, *, crank_props=None):
    """``crank`` (counter values, any dtype) as channel "Counters"/"crank" beside the ADC codes."""
    import nptdms

    objs = [nptdms.RootObject({"rig": "sim, tooth counter"}),
            nptdms.ChannelObject("Counters", "crank", np.asarray(crank),
                                 {"timebase_hz": TIMEBASE_HZ} if crank_props is None else crank_props)]
    for j, ch in enumerate(run.channels):
        objs.append(nptdms.ChannelObject("ADC", ADC_NAMES[ch.name], np.ascontiguousarray(run.codes[:, j]),
                                         adc_props(ch, run.sample_rate_hz)))
    with nptdms.TdmsWriter(str(path)) as w:
        w.write_segment(objs)
    return path


def write_mf4(path, run: Run, crank, edge_times_s):
    """``crank`` on a time master of ``edge_times_s`` in group "Counters", the ADC codes in "ADC"."""
    from asammdf import MDF, Signal

    from helpers.mdf import props_comment

    m = MDF(version="4.10")
    m.append([Signal(np.asarray(crank), np.asarray(edge_times_s, np.float64), name="crank",
                     comment=props_comment("tooth counter", {"timebase_hz": TIMEBASE_HZ}))], acq_name="Counters")
    t = np.arange(run.codes.shape[0]) / run.sample_rate_hz
    sigs = []
    for j, ch in enumerate(run.channels):
        props = {k: v for k, v in adc_props(ch, run.sample_rate_hz).items() if k not in ("unit_string", "wf_increment")}
        sigs.append(Signal(np.ascontiguousarray(run.codes[:, j]), t, name=ADC_NAMES[ch.name], unit=ch.unit,
                           comment=props_comment("ADC channel", props)))
    m.append(sigs, acq_name="ADC", common_timebase=True)
    m.save(path, overwrite=True)
    m.close()
    return path


def write_csv(path, run: Run, crank):
    """One row per ADC sample: time, the codes of each channel, and the counter values one per row
    (empty cells after the last)."""
    n = run.codes.shape[0]
    crank = np.asarray(crank)
    assert crank.size <= n
    names = [ADC_NAMES[ch.name] for ch in run.channels]
    with open(path, "w") as fh:
        fh.write("Time [s]," + ",".join(names) + ",crank ticks\n")
        for i in range(n):
            c = str(int(crank[i])) if i < crank.size else ""
            fh.write(f"{i / run.sample_rate_hz:.9f}," + ",".join(str(int(v)) for v in run.codes[i]) + f",{c}\n")
    return path


def mapping(fmt: str, run: Run, crank: str = "", *, counters: str = "") -> str:
    """The mapping of a file of :func:`write_tdms` / :func:`write_mf4` / :func:`write_csv`:
    ``crank`` extra lines of ``[counters.crank]``, ``counters`` of ``[counters]``."""
    where = {"tdms": 'group = "{g}"\nchannel = "{c}"\n', "mdf": 'channel = "{c}"\n', "csv": 'column = "{c}"\n'}[fmt]
    text = '[csv]\ntime_column = "Time [s]"\n' if fmt == "csv" else ""
    text += f"[counters]\n{counters}" if counters else ""
    text += "[counters.crank]\n" + where.format(g="Counters", c="crank ticks" if fmt == "csv" else "crank")
    text += ('timebase_hz = 80e6\n' if fmt == "csv" else "") + crank
    for ch in run.channels:
        text += f"[analog.channels.{ch.name}]\n" + where.format(g="ADC", c=ADC_NAMES[ch.name])
        if fmt == "csv":
            text += (f"volts_per_code = {ch.volts_per_code!r}\nunit_per_volt = {ch.unit_per_volt!r}\n"
                     'unit = "bar"\n')
    return text + run.engine_toml


def exact_time(ticks) -> list[str]:
    """Edge times ``ticks / 80 MHz`` printed exactly (12.5 ns = 125e-10 s: ten decimals), so that
    an edge list reads back the floats a counter's ticks give."""
    out = []
    for k in np.asarray(ticks, np.int64) * 125:
        sign, k = ("-" if k < 0 else ""), abs(int(k))
        out.append(f"{sign}{k // 10**10}.{k % 10**10:010d}")
    return out


def write_edge_list(path, rise_ticks, fall_ticks=None, *, high_ticks: int = 20_000):
    """A logic analyser's edge list of the same tooth edges: a row at t = 0 (low), then each tooth
    rising at ``rise_ticks`` and falling at ``fall_ticks`` (default ``high_ticks`` after each rise),
    times exact (:func:`exact_time`)."""
    rise = np.asarray(rise_ticks, np.int64)
    fall = rise + high_ticks if fall_ticks is None else np.asarray(fall_ticks, np.int64)
    t = np.concatenate([rise, fall])
    level = np.concatenate([np.ones(rise.size, np.int8), np.zeros(fall.size, np.int8)])
    order = np.argsort(t, kind="stable")
    t, level = np.concatenate([[0], t[order]]), np.concatenate([[0], level[order]])
    with open(path, "w") as fh:
        fh.write("Time [s],crank\n")
        fh.writelines(f"{s},{v}\n" for s, v in zip(exact_time(t), level))
    return path
