"""The simulated test bed with a crank tooth wheel instead of its encoder (``--source sim-teeth``).

The simulated test bed (:class:`~crankpress.acquire.sim.testbed.SimTestBed`) records an
encoder; an engine with a production crank wheel - a 36-2-1, a 36-2-2-2, any
:mod:`crankpress.wheel` pattern - is recorded by this source instead:

* default: the test bed's pressure ADC blocks, and the wheel's tooth times as a capture
  board beside the ADC latches them (:class:`~crankpress.recording.blocks.ToothBlock` on the
  ADC's time axis, an 80 MHz timer; kind ``tooth_wheel``): ``crankpress process`` gives every
  per-cycle figure on that wheel;
* ``--can``: the wheel as an ECU streams it on a CAN bus (the frames of
  docs/can-frame-layout.md from :class:`~crankpress.acquire.sim.ecu.SimEcu`, decoded as the
  live CAN source decodes them; kind ``can_frames``, no pressure and no ground truth, as a
  CAN log's import).

Tooth 0 (the first tooth after the reference gap, crankpress.wheel) lies ``--first-tooth-deg``
after the firing TDC of cylinder 1; the recording's engine states it as ``tdc_offset_deg``.
Without ``--can`` the test bed's ground truth is recorded under ``/truth/`` as with
``--source sim``; its encoder counters are not.

    crankpress record --source sim-teeth --crank-wheel 36-2-1 --rpm 2400 --cycles 20 -o run.mcap
    crankpress record --source sim-teeth --can --crank-wheel 36-2-2-2 -o ecu.mcap
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from ...number_format import number
from ...recording.blocks import CounterBlock, TruthEncoder, TruthKinematics
from ...recording.info import RecordingKind
from ...wheel import Wheel, WheelError, parse_wheel
from ..can_frames import FrameLayout
from ..sources import Option, Source, SourceError
from .ecu import EcuConfig, SimEcu, ToothWheelConfig, tooth_times_from_truth
from .testbed import SimTestBed

__all__ = ["SimTeethSource", "CAPTURE_TIMER_HZ"]

#: Timer of the simulated capture board that latches the teeth beside the ADC, Hz.
CAPTURE_TIMER_HZ = 80e6
#: The test bed's options this source shares (same keywords and defaults as ``--source sim``).
_BED_FLAGS = ("--rpm", "--load", "--cycles", "--seed", "--motored", "--config", "--sample-rate")


class SimTeethSource(Source):
    """The simulated test bed's engine with a crank tooth wheel (module docstring).

    Parameters
    ----------
    testbed : SimTestBed
        The simulated engine and test point (its encoder is not recorded).
    crank_wheel : str or Wheel
        The crank wheel (a crankpress.wheel pattern such as ``"36-2-1"``, default 60-2).
    first_tooth_deg : float
        Angle of tooth 0 after the firing TDC of cylinder 1, deg.
    can : bool
        Record the wheel as an ECU's CAN tooth stream instead of teeth beside the ADC.
    """

    name = "sim-teeth"
    description = ("the simulated test bed with a crank tooth wheel instead of its encoder (--crank-wheel "
                   "36-2-1 ...): teeth beside the pressure ADC, or with --can an ECU's CAN tooth stream")
    options = (
        *(o for o in SimTestBed.options if o.flag in _BED_FLAGS),
        Option("--crank-wheel", str, "crank wheel pattern to simulate, e.g. 36-2-1, 36-2-2-2 (default 60-2)"),
        Option("--first-tooth-deg", number(float, unit="deg"),
               "angle of tooth 0 (first after the reference gap) after firing TDC, "
               "deg (default 78)", 78.0),
        Option("--can", bool, "record the wheel as an ECU's CAN tooth stream (no pressure)", False),
    )
    metadata_sections = ("engine", "sensors", "test_point", "simulator", "seed")

    def __init__(self, testbed: SimTestBed, *, crank_wheel: str | Wheel = "60-2", first_tooth_deg: float = 78.0,
                 can: bool = False) -> None:
        from ..can_stream import ToothStreamDecoder

        if testbed.mode == "coast_down":
            raise SourceError("--source sim-teeth records the engine; the coast-down rig has no crank wheel")
        try:
            self.wheel = parse_wheel(crank_wheel)
        except WheelError as exc:
            raise SourceError(f"--crank-wheel: {exc}") from None
        self.testbed, self.first_tooth_deg, self.can = testbed, float(first_tooth_deg), bool(can)
        self.wheel_config = ToothWheelConfig(pattern=self.wheel.name, first_tooth_deg=self.first_tooth_deg)
        self.duration_s = testbed.duration_s
        self.decoder: ToothStreamDecoder | None = None

    @classmethod
    def from_options(cls, *, rpm: float = 1000.0, load: float = 10.0, cycles: int = 400, seed: int = 0,
                     motored: bool = False, config: str | Path | None = None, sample_rate: float | None = None,
                     crank_wheel: str | None = None, first_tooth_deg: float = 78.0,
                     can: bool = False) -> SimTeethSource:
        """The source from its :attr:`options` (the test bed's as for ``--source sim``)."""
        bed = SimTestBed.from_options(rpm=rpm, load=load, cycles=cycles, seed=seed, motored=motored, config=config,
                                      sample_rate=sample_rate)
        return cls(bed, crank_wheel=crank_wheel or "60-2", first_tooth_deg=first_tooth_deg, can=can)

    @classmethod
    def recording_stem(cls, *, rpm: float = 1000.0, load: float = 10.0, seed: int = 0, crank_wheel: str | None = None,
                       can: bool = False, **options: Any) -> str:
        wheel = (crank_wheel or "60-2").replace(" ", "_")
        return f"sim_{wheel}{'_can' if can else ''}_{rpm:g}rpm_{load:g}Nm_seed{seed}"

    def recording_kind(self) -> RecordingKind:
        return RecordingKind.CAN_FRAMES if self.can else RecordingKind.TOOTH_WHEEL

    def metadata(self) -> dict:
        meta = self.testbed.metadata()
        engine = dict(meta["engine"], tdc_offset_deg=self.first_tooth_deg)
        sensors = {k: v for k, v in meta["sensors"].items() if k not in ("encoder", "counters")}
        if self.can:
            sensors.pop("adc", None)
        sensors["tooth_wheel"] = {"channel": "crank", "crank_wheel": self.wheel.name,
                                  "first_tooth_deg": self.first_tooth_deg,
                                  "timer_hz": EcuConfig.timer_hz if self.can else CAPTURE_TIMER_HZ,
                                  "output": "can" if self.can else "capture board beside the ADC"}
        return {"engine": engine, "sensors": sensors, "test_point": meta["test_point"],
                "simulator": meta["simulator"], "seed": meta["seed"]}

    def blocks(self) -> Iterator:
        from ..sampled_edges import tooth_block

        if self.can:
            yield from self._can_blocks()
            return
        wheel, event = self.wheel, self.wheel.sync_tables.event
        prev: TruthKinematics | None = None
        last_t, n = -np.inf, 0
        for b in self.testbed.blocks():
            if isinstance(b, (CounterBlock, TruthEncoder)):
                continue  # the encoder is replaced by the wheel
            if isinstance(b, TruthKinematics) and len(b):
                ts, tooth = self._teeth(prev, b)
                keep = ts > last_t
                ts, tooth = ts[keep], tooth[keep]
                if ts.size:
                    yield tooth_block(ts, event[tooth], wheel=wheel, timer_hz=CAPTURE_TIMER_HZ, first_tooth=n)
                    n += ts.size
                    last_t = float(ts[-1])
                prev = b
            yield b

    def _teeth(self, prev: TruthKinematics | None, b: TruthKinematics) -> tuple[np.ndarray, np.ndarray]:
        """Tooth times and numbers from the end of the previous truth block to the end of ``b``."""
        blocks = [b] if prev is None else [TruthKinematics(
            prev.theta0_deg + prev.step_deg * (len(prev) - 1), prev.step_deg, prev.t_s[-1:], prev.omega_rad_s[-1:],
            prev.alpha_rad_s2[-1:], float(prev.t_s[-1])), b]
        return tooth_times_from_truth(blocks, self.wheel_config)

    def _can_blocks(self) -> Iterator:
        from ..can_stream import ToothStreamDecoder

        truth = [b for b in self.testbed.blocks() if isinstance(b, TruthKinematics)]
        ts, tooth = tooth_times_from_truth(truth, self.wheel_config)
        frames = SimEcu(ts, tooth, wheel=self.wheel_config, ecu=EcuConfig(seed=self.testbed.seed)).frames()
        self.decoder = dec = ToothStreamDecoder(FrameLayout(), bus_channel="sim", wheel=self.wheel)
        for msg in frames:
            yield from dec.feed_message(msg)
        yield from dec.finish()
