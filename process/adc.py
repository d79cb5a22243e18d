"""What processing takes differently from a recording's own ADC metadata, applied to its analogue blocks
as they enter the chain (:meth:`AdcCorrection.correct`: offline in
:func:`~crankpress.process.offline.read_blocks`, the one place raw blocks enter it, live in
:class:`~crankpress.process.pipeline.LivePipeline`, ``record --process``): the ADC's clock against the
counters' (``--adc-clock-ppm``, what :func:`~crankpress.process.tdc.clock_drift_warning` measures) and
the scaling of the channels an engine description states (``[sensors.<channel>] unit_per_volt``,
``unit_offset``: a sensor's sensitivity from its calibration sheet, docs/engine.md).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, TypeVar

from ..recording import blocks as B

if TYPE_CHECKING:
    from ..engine_description import EngineDescription
    from ..recording.info import RecordingInfo

__all__ = ["ADC_CLOCK_PPM_MAX", "AdcCorrection", "adc_clock_problem", "adc_correction"]

_Block = TypeVar("_Block")

#: The largest ADC clock error taken, ppm (1 %): quartz crystals are off by tens of ppm, a rate rounded
#: where it was entered by up to a few thousand; beyond this the stated sample rate is wrong, and it is
#: stated right where the recording was made or imported.
ADC_CLOCK_PPM_MAX = 10000.0
#: The scaling keys of ``[sensors.<channel>]`` that processing applies.
SCALING_KEYS = ("unit_per_volt", "unit_offset")


def adc_clock_problem(adc_clock_ppm: float) -> str | None:
    """Why ``adc_clock_ppm`` is not an ADC clock's error (beyond :data:`ADC_CLOCK_PPM_MAX`), else None."""
    if math.isfinite(adc_clock_ppm) and abs(adc_clock_ppm) <= ADC_CLOCK_PPM_MAX:
        return None
    return (f"adc_clock_ppm = {adc_clock_ppm:g}: at most {ADC_CLOCK_PPM_MAX:g} ppm (1 %; crystals are off by tens "
            "of ppm); a larger error is a wrong sample rate: state the right one where the recording was made or "
            "imported")


@dataclass(frozen=True)
class AdcCorrection:
    """The ADC's clock (``clock_ppm``: it runs that many ppm fast against the counters') and the channels'
    scalings (``scalings``: ``{channel: {"unit_per_volt": ..., "unit_offset": ...}}``, either key) that
    replace the recording's; ``notes``: what was replaced, for the summary."""

    clock_ppm: float = 0.0
    scalings: dict = field(default_factory=dict)
    notes: tuple = ()

    def __bool__(self) -> bool:
        return bool(self.clock_ppm) or bool(self.scalings)

    def apply(self, block: B.AnalogBlock) -> B.AnalogBlock:
        """``block`` on the counters' clock (its rate the stated one times ``1 + clock_ppm 1e-6``, its
        time from that) and with its channels' scalings replaced."""
        if self.scalings:
            block = replace(block, channels=tuple(replace(ch, **self.scalings[ch.name]) if ch.name in self.scalings
                                                  else ch for ch in block.channels))
        if self.clock_ppm:
            rate_hz = block.sample_rate_hz * (1.0 + 1e-6 * self.clock_ppm)
            block = replace(block, sample_rate_hz=rate_hz, time_s=block.first_sample / rate_hz)
        return block

    def correct(self, block: _Block) -> _Block:
        """``block`` as the chain takes it: an analogue block :meth:`apply`'d when anything is replaced, any
        other block (and every block when nothing is) as it is; the one rule of the offline read
        (:func:`~crankpress.process.offline.read_blocks`) and of the live chain
        (:class:`~crankpress.process.pipeline.LivePipeline`)."""
        if self and isinstance(block, B.AnalogBlock):
            return self.apply(block)  # type: ignore[return-value]  # an AnalogBlock for an AnalogBlock
        return block

    def provenance(self) -> dict:
        """The derived file's provenance keys (none when nothing is replaced)."""
        out: dict = {}
        if self.clock_ppm:
            out["adc_clock_ppm"] = self.clock_ppm
        if self.scalings:
            out["channel_scaling"] = {name: dict(s) for name, s in sorted(self.scalings.items())}
        return out

    def sensors_metadata(self, sensors: object) -> object:
        """A recording's ``sensors`` metadata section with the replaced scalings (the derived file's)."""
        if not self.scalings or not isinstance(sensors, dict) or not isinstance(sensors.get("adc"), dict):
            return sensors
        adc = sensors["adc"]
        chans = [({**ch, **self.scalings[ch["name"]]} if isinstance(ch, dict) and ch.get("name") in self.scalings
                  else ch) for ch in adc.get("channels", [])]
        return {**sensors, "adc": {**adc, "channels": chans}}


def adc_correction(info: RecordingInfo, engine: EngineDescription | None, clock_ppm: float = 0.0, *,
                   stated: str = "the engine description") -> AdcCorrection:
    """The :class:`AdcCorrection` of ``info``'s recording processed with ``engine`` (its ``[sensors]``
    scalings; ``stated`` names where they come from) and an ADC clock ``clock_ppm`` off.

    Raises
    ------
    ValueError
        ``clock_ppm`` beyond :data:`ADC_CLOCK_PPM_MAX`; a ``[sensors.<channel>]`` scaling of a channel
        the recording does not have, or in another unit than the channel's (the message names both).
    """
    problem = adc_clock_problem(clock_ppm)
    if problem is not None:
        raise ValueError(f"{info.name}: {problem}")
    stated_sensors = engine.sensors if engine is not None else {}
    channels = _recorded_channels(info)
    scalings: dict = {}
    notes: list[str] = []
    for name, table in stated_sensors.items():
        wanted = {k: float(table[k]) for k in SCALING_KEYS if k in table}
        if not wanted:
            continue
        recorded = channels.get(name)
        if recorded is None:
            raise ValueError(f"{info.name}: [sensors.{name}] of {stated} states a scaling of channel {name!r}, which "
                             f"the recording does not have (its channels: {', '.join(channels) or 'none'}); name one "
                             "of them in [sensors.<channel>], or leave the table out")
        unit = table.get("unit")
        if unit is not None and recorded.get("unit") is not None and unit != recorded["unit"]:
            raise ValueError(f"{info.name}: [sensors.{name}] of {stated} is in {unit}, the recording's {name} in "
                             f"{recorded.get('unit')}: state unit_per_volt in {recorded.get('unit')} per volt")
        if "unit_per_volt" in wanted and not (math.isfinite(wanted["unit_per_volt"]) and wanted["unit_per_volt"]):
            raise ValueError(f"{info.name}: [sensors.{name}] unit_per_volt = {wanted['unit_per_volt']:g} of {stated}: "
                             "a sensor's sensitivity is a finite number other than 0")
        if all(recorded.get(k) == v for k, v in wanted.items()):
            continue
        scalings[name] = wanted
        was = (", ".join(f"{k} {recorded[k]:g}" for k in wanted) if all(isinstance(recorded.get(k), (int, float))
                                                                       for k in wanted) else "not in its metadata")
        now = ", ".join(f"{k} {v:g}" for k, v in wanted.items())
        notes.append(f"channel {name} scaled as {stated} states ({now}; the recording's: {was})")
    return AdcCorrection(clock_ppm, scalings, tuple(notes))


def _recorded_channels(info: RecordingInfo) -> dict[str, dict]:
    """The recording's ADC channels as its ``sensors.adc`` metadata describe them, by name (a channel
    named only by the blocks: its name alone)."""
    sensors = info.metadata.get("sensors")
    adc = sensors.get("adc") if isinstance(sensors, dict) else None
    listed: Sequence = adc.get("channels", []) if isinstance(adc, dict) else []
    out = {ch["name"]: ch for ch in listed if isinstance(ch, dict) and isinstance(ch.get("name"), str)}
    for name in info.analog_channels or ():
        out.setdefault(name, {"name": name})
    return out
