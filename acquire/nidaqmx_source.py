"""NI-DAQmx live source (optional extra ``nidaqmx``): counters + ADC, started by TDC.

Two counter tasks measure periods of the 1 ppr and 360 ppr encoder trains in ticks of
the 80 MHz timebase; one analogue task samples the pressure channels as raw int16 codes;
all three arm on the digital start trigger (the 1 ppr index at TDC), so counter edge 0
and ADC row 0 coincide. Everything that does not touch hardware - the task plan built
from the configuration, its application to a DAQmx-like API, and the conversion of
reads into blocks - is plain Python and tested without NI hardware; where the ``nidaqmx``
package or the NI driver is missing, :class:`NidaqmxSource` fails with one clear
:class:`~crankpress.acquire.sources.SourceError`.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..documents import read_toml
from ..recording.blocks import AnalogBlock, AnalogChannel, CounterBlock, CounterKind
from ..recording.info import RecordingKind
from .sources import DURATION_S, Option, Source, SourceError

__all__ = ["CounterTaskConfig", "AnalogTaskConfig", "DaqmxConfig", "TaskStep", "plan_tasks",
           "apply_plan", "counter_block_from_read", "analog_block_from_read", "NidaqmxSource"]


@dataclass(frozen=True)
class CounterTaskConfig:
    """Period measurement of one encoder train on one counter."""

    role: str  # "rev" or "deg"
    counter: str  # e.g. "Dev1/ctr0"
    input_terminal: str  # e.g. "/Dev1/PFI8"
    timebase: str = "80MHzTimebase"
    timebase_hz: float = 80e6
    min_period_ticks: int = 4
    max_period_ticks: int = 2**32 - 1


@dataclass(frozen=True)
class AnalogTaskConfig:
    """Simultaneous sampling of the ADC channels (raw codes)."""

    channels: tuple  # ((role, physical channel, unit, unit_per_volt, unit_offset, sensor), ...)
    sample_rate_hz: float = 100e3
    range_v: float = 10.0
    bits: int = 16


@dataclass(frozen=True)
class DaqmxConfig:
    """The whole NI-DAQmx set-up."""

    counters: tuple = field(default_factory=tuple)
    analog: AnalogTaskConfig | None = None
    trigger_terminal: str = "/Dev1/PFI8"
    trigger_edge: str = "rising"
    samples_per_read: int = 10_000
    buffer_s: float = 10.0

    @classmethod
    def from_toml(cls, path: str | Path) -> DaqmxConfig:
        """Read ``[trigger]``, ``[[counter]]`` and ``[analog]`` (+ ``[[analog.channel]]``).

        A missing, unreadable, non-TOML, empty or invalid file is a :class:`SourceError`
        naming it.
        """
        try:
            data = read_toml(path)
        except (OSError, ValueError) as exc:  # TOMLDecodeError and UnicodeDecodeError are ValueErrors
            raise SourceError(f"{path}: cannot read the NI-DAQmx configuration: {exc}") from exc
        if not data.get("counter") and not data.get("analog"):
            raise SourceError(f"{path}: the NI-DAQmx configuration has no [[counter]] or [analog] table "
                              "(docs/importing.md)")
        try:
            counters = tuple(CounterTaskConfig(**c) for c in data.get("counter", []))
            a = dict(data.get("analog", {}))
            chans = tuple((c["role"], c["physical"], c.get("unit", "V"), float(c.get("unit_per_volt", 1.0)),
                           float(c.get("unit_offset", 0.0)), c.get("sensor", ""))
                          for c in a.pop("channel", []))
            analog = AnalogTaskConfig(channels=chans, **a) if chans else None
            trig = data.get("trigger", {})
            return cls(counters, analog, trig.get("terminal", "/Dev1/PFI8"),
                       trig.get("edge", "rising"), **data.get("read", {}))
        except (TypeError, KeyError, ValueError, AttributeError) as exc:
            raise SourceError(f"{path}: invalid NI-DAQmx configuration: {exc}") from exc

    def validate(self) -> None:
        roles = [c.role for c in self.counters]
        if sorted(roles) not in (["deg", "rev"], ["deg"], ["rev"]):
            raise SourceError(f"counter roles must be rev and/or deg (once each), got {roles}")
        if self.trigger_edge not in ("rising", "falling"):
            raise SourceError(f"trigger edge must be rising or falling, got {self.trigger_edge!r}")
        if self.analog is not None and not 1e3 <= self.analog.sample_rate_hz <= 2.5e6:
            raise SourceError("analog sample_rate_hz must lie in [1e3, 2.5e6]")


@dataclass(frozen=True)
class TaskStep:
    """One configuration call on a task: ``task.<path>(*args, **kwargs)`` or, with
    ``value`` set, the attribute assignment ``task.<path> = value``."""

    task: str
    path: str
    kwargs: dict = field(default_factory=dict)
    value: object = None


def plan_tasks(cfg: DaqmxConfig) -> list:
    """The DAQmx calls that set up every task, in order (hardware-independent)."""
    cfg.validate()
    steps = []
    edge = "RISING" if cfg.trigger_edge == "rising" else "FALLING"
    for c in cfg.counters:
        t = f"ci_{c.role}"
        steps += [
            TaskStep(t, "ci_channels.add_ci_period_chan", {
                "counter": c.counter, "min_val": float(c.min_period_ticks),
                "max_val": float(c.max_period_ticks), "units": "TimeUnits.TICKS",
                "edge": "Edge.RISING"}),
            TaskStep(t, "ci_channels[0].ci_ctr_timebase_src", value=c.timebase),
            TaskStep(t, "ci_channels[0].ci_period_term", value=c.input_terminal),
            TaskStep(t, "timing.cfg_implicit_timing", {
                "sample_mode": "AcquisitionType.CONTINUOUS",
                "samps_per_chan": int(cfg.buffer_s * 1000)}),
            TaskStep(t, "triggers.arm_start_trigger.trig_type", value="TriggerType.DIGITAL_EDGE"),
            TaskStep(t, "triggers.arm_start_trigger.dig_edge_src", value=cfg.trigger_terminal),
            TaskStep(t, "triggers.arm_start_trigger.dig_edge_edge", value=f"Edge.{edge}"),
        ]
    if cfg.analog is not None:
        a = cfg.analog
        for role, phys, *_ in a.channels:
            steps.append(TaskStep("ai", "ai_channels.add_ai_voltage_chan", {
                "physical_channel": phys, "name_to_assign_to_channel": role,
                "min_val": -a.range_v, "max_val": a.range_v}))
        steps += [
            TaskStep("ai", "timing.cfg_samp_clk_timing", {
                "rate": a.sample_rate_hz, "sample_mode": "AcquisitionType.CONTINUOUS",
                "samps_per_chan": int(a.sample_rate_hz * cfg.buffer_s)}),
            TaskStep("ai", "triggers.start_trigger.cfg_dig_edge_start_trig", {
                "trigger_source": cfg.trigger_terminal, "trigger_edge": f"Edge.{edge}"}),
        ]
    return steps


def _resolve(module, value):
    """``"Edge.RISING"`` -> ``module.constants.Edge.RISING`` (other values unchanged)."""
    if isinstance(value, str) and value.split(".")[0] in (
            "Edge", "TimeUnits", "AcquisitionType", "TriggerType"):
        enum_name, member = value.split(".")
        return getattr(getattr(module.constants, enum_name), member)
    return value


def _walk(obj, path):
    for part in path.split("."):
        if part.endswith("]"):
            name, idx = part[:-1].split("[")
            obj = getattr(obj, name)[int(idx)]
        else:
            obj = getattr(obj, part)
    return obj


def apply_plan(module: Any, tasks: dict, steps: Iterable[TaskStep]) -> None:
    """Apply ``steps`` to ``tasks`` (name -> task object) of a DAQmx-like ``module``."""
    for s in steps:
        task = tasks[s.task]
        head, _, last = s.path.rpartition(".")
        target = _walk(task, head) if head else task
        if s.value is not None:
            setattr(target, last, _resolve(module, s.value))
        else:
            getattr(target, last)(**{k: _resolve(module, v) for k, v in s.kwargs.items()})


def counter_block_from_read(role: str, periods_ticks: np.ndarray, first_edge: int, time_s: float,
                            timebase_hz: float = 80e6) -> CounterBlock:
    """A PERIOD :class:`CounterBlock` from one counter read (uint32 ticks)."""
    p = np.asarray(periods_ticks)
    if p.dtype != np.uint32:
        raise SourceError(f"counter read must be uint32 ticks, got {p.dtype}")
    return CounterBlock(role, CounterKind.PERIOD, float(timebase_hz), 32, int(first_edge),
                        np.ascontiguousarray(p), float(time_s))


def analog_channels(a: AnalogTaskConfig) -> tuple:
    vpc = 2.0 * a.range_v / (1 << a.bits)
    return tuple(AnalogChannel(role, unit, vpc, 0.0, upv, uoff, sensor)
                 for role, _, unit, upv, uoff, sensor in a.channels)


def analog_block_from_read(channels: tuple, codes_ch_by_n: np.ndarray, sample_rate_hz: float,
                           first_sample: int) -> AnalogBlock:
    """An :class:`AnalogBlock` from an unscaled read (int16, shape (n_channels, n))."""
    c = np.asarray(codes_ch_by_n)
    if c.dtype != np.int16 or c.ndim != 2 or c.shape[0] != len(channels):
        raise SourceError(f"analogue read must be int16 of shape ({len(channels)}, n), "
                          f"got {c.dtype} {c.shape}")
    return AnalogBlock(tuple(channels), float(sample_rate_hz), int(first_sample),
                       np.ascontiguousarray(c.T), first_sample / sample_rate_hz)


class NidaqmxSource(Source):
    """Live NI-DAQmx acquisition (needs the ``nidaqmx`` package and the NI driver)."""

    name = "nidaqmx"
    kind = RecordingKind.ENCODER
    description = "NI-DAQmx counters and ADC, armed on the TDC trigger (needs the nidaqmx extra and the NI driver)"
    options = (
        Option("--daq-config", Path, "NI-DAQmx task configuration (TOML, docs/importing.md)"),
        Option("--duration", DURATION_S, "stop after this much recorded time, s (default: until Ctrl-C)"),
    )
    metadata_sections = ("nidaqmx",)

    def __init__(self, config: DaqmxConfig, *, duration_s: float | None = None) -> None:
        config.validate()
        self.config = config
        self.duration_s = duration_s
        self._tasks: dict[str, Any] = {}
        try:
            import nidaqmx  # noqa: F401
            from nidaqmx.system import System
            _ = System.local().driver_version  # probe: raises where the NI driver is absent
        except ImportError as exc:
            raise SourceError("the NI-DAQmx source needs the nidaqmx package; install it with "
                              "pip install 'crankpress[nidaqmx]' (and NI-DAQmx from ni.com)") from exc
        except Exception as exc:
            raise SourceError(f"the NI-DAQmx driver is not available ({exc}); install NI-DAQmx "
                              "from ni.com on a machine with the NI hardware") from exc

    @classmethod
    def from_options(cls, *, daq_config: str | Path | None = None, duration: float | None = None) -> NidaqmxSource:
        """The source from its :attr:`options` (``--daq-config`` is required)."""
        if not daq_config:
            raise SourceError("--source nidaqmx needs --daq-config FILE.toml (docs/importing.md)")
        config = DaqmxConfig.from_toml(daq_config)
        try:
            config.validate()
        except SourceError as exc:
            raise SourceError(f"{daq_config}: {exc}") from None
        return cls(config, duration_s=duration)

    def metadata(self) -> dict:
        c = self.config
        return {"nidaqmx": {"trigger": c.trigger_terminal,
                            "counters": [vars(x) for x in c.counters],
                            "analog": None if c.analog is None else {
                                "sample_rate_hz": c.analog.sample_rate_hz,
                                "channels": [list(x) for x in c.analog.channels]}}}

    def blocks(self) -> Iterator:  # pragma: no cover - needs NI hardware
        import nidaqmx
        from nidaqmx.stream_readers import AnalogUnscaledReader, CounterReader

        cfg = self.config
        names = {s.task for s in plan_tasks(cfg)}
        self._tasks = {n: nidaqmx.Task(n) for n in names}
        apply_plan(nidaqmx, self._tasks, plan_tasks(cfg))
        readers = {n: (CounterReader(t.in_stream) if n.startswith("ci_") else
                       AnalogUnscaledReader(t.in_stream)) for n, t in self._tasks.items()}
        for t in self._tasks.values():
            t.start()
        chans = analog_channels(cfg.analog) if cfg.analog else ()
        edges = {c.role: 0 for c in cfg.counters}
        time_s = {c.role: 0.0 for c in cfg.counters}
        n_ai = 0
        while self.duration_s is None or n_ai / (cfg.analog.sample_rate_hz if cfg.analog else 1) < self.duration_s:
            for c in cfg.counters:
                t = self._tasks[f"ci_{c.role}"]
                n = t.in_stream.avail_samp_per_chan
                if n:
                    buf = np.empty(n, dtype=np.uint32)
                    readers[f"ci_{c.role}"].read_many_sample_uint32(buf, number_of_samples_per_channel=n)
                    yield counter_block_from_read(c.role, buf, edges[c.role], time_s[c.role], c.timebase_hz)
                    edges[c.role] += n
                    time_s[c.role] += float(buf.sum(dtype=np.float64)) / c.timebase_hz
            if cfg.analog:
                buf = np.empty((len(chans), cfg.samples_per_read), dtype=np.int16)
                readers["ai"].read_int16(buf, number_of_samples_per_channel=cfg.samples_per_read)
                yield analog_block_from_read(chans, buf, cfg.analog.sample_rate_hz, n_ai)
                n_ai += cfg.samples_per_read

    def close(self) -> None:
        tasks, self._tasks = self._tasks, {}
        for t in tasks.values():  # pragma: no cover - needs NI hardware
            t.close()
