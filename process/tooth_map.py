"""The tooth path's crank angle <-> time map: tooth angles in the chain's frame, tooth
times on the ADC's time base.

The teeth stage (:mod:`.teeth`) numbers angles in the *wheel frame* (0 = tooth 0, the
first tooth after the gap, of the first synchronised revolution) and times in ticks
since the stream's first tooth. Kinematics and pressure need one map for both:

* **Angles.** The reference tooth lies ``tdc_offset_deg`` after the firing TDC of
  cylinder 1 (the engine description's sign convention), so tooth ``p`` of revolution
  ``r`` sits at ``360 r + tooth_deg[p] + (tdc_offset_deg mod 360)``: 0 is then a TDC of
  cylinder 1, firing or gas-exchange, which the pressure (:mod:`.phase`) tells apart,
  exactly as the 1 ppr index on the encoder path. Unknown offset (None): the wheel frame.
* **Times.** The first :class:`~crankpress.recording.blocks.ToothBlock`'s ``time_s`` is
  the time of the stream's first tooth on the ADC's time axis (sample 0 at 0 s, as the
  importer of sampled pickup signals writes it), so the ticks are moved by that many
  timer ticks; the analogue samples then line up with the teeth.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from ..wheel import Wheel
from .calibration import EncoderCalibration
from .order_filter import ORDER_FILTER_CUTOFF_ORDER
from .revolutions import Revolutions
from .state import evolve

if TYPE_CHECKING:
    from .tooth_calibration import ToothCalibration

__all__ = ["kinematics_step_deg", "frame_shift_deg", "tooth_angles_deg", "tooth_mark_table", "origin_ticks",
           "on_adc_time_base"]


def kinematics_step_deg(teeth: int, max_order: float = ORDER_FILTER_CUTOFF_ORDER) -> float:
    """Kinematics grid step of a ``teeth``-position wheel: the tooth pitch (6 deg on a 60-2
    wheel), halved (or more) until a revolution holds more than ``2 max_order`` samples,
    the order filter's need (5 deg on a 36-1 wheel)."""
    per_rev = teeth * (int(2 * max_order) // teeth + 1)
    return 360.0 / per_rev


def frame_shift_deg(tdc_offset_deg: float | None) -> float:
    """Angle added to the wheel frame: ``tdc_offset_deg`` mod 360 (0 when unknown), deg."""
    if tdc_offset_deg is None:
        return 0.0
    if not math.isfinite(tdc_offset_deg):
        raise ValueError(f"tdc_offset_deg must be a finite angle in deg, got {tdc_offset_deg}")
    return float(tdc_offset_deg) % 360.0


def tooth_angles_deg(calibration: ToothCalibration | None, teeth: int, missing: int,
                     wheel: Wheel | None = None) -> np.ndarray:
    """Wheel-frame angle of each present tooth, deg: the wheel's nominal angles (``wheel``, else
    the ``teeth - missing`` wheel's pitch), or a tooth calibration's."""
    w = wheel if wheel is not None else Wheel.missing_tooth(teeth, missing)
    if calibration is None:
        return w.tooth_deg
    tooth_deg = np.asarray(calibration.tooth_deg, dtype=np.float64)
    if tooth_deg.shape != (w.n_teeth,):
        raise ValueError(f"tooth calibration has {tooth_deg.shape[0]} teeth, the wheel {w.name} "
                         f"has {w.n_teeth}")
    return tooth_deg


def tooth_mark_table(calibration: ToothCalibration | None, teeth: int, missing: int,
                     tdc_offset_deg: float | None, wheel: Wheel | None = None) -> EncoderCalibration:
    """The tooth angles in the chain's frame as the mark table the kinematics and pressure
    stages take (one mark per present tooth)."""
    marks = tooth_angles_deg(calibration, teeth, missing, wheel) + frame_shift_deg(tdc_offset_deg)
    source = calibration.source if calibration is not None else "nominal tooth pitch"
    return EncoderCalibration(mark_deg=marks, source=source)


def origin_ticks(time_s: float, timer_hz: float) -> int:
    """Timer ticks from ADC sample 0 to the stream's first tooth (``time_s`` s after it): the floor,
    as the importers' ticks are (``acquire/sampled_edges.py``: ``_ticks``), a time that is a whole
    number of ticks up to float64 rounding (``k / timer_hz``, a tooth counter's edge) counted as that tick."""
    x = time_s * timer_hz
    r = round(x)
    return int(r) if abs(x - r) <= 4.0 * math.ulp(abs(r)) else int(math.floor(x))


def on_adc_time_base(revs: Revolutions, origin: int) -> Revolutions:
    """``revs`` with its tooth ticks counted from ADC sample 0 instead of the first tooth
    (flagged rows and lost ends keep their -1)."""
    if not origin or not len(revs):
        return revs
    marks = np.where(revs.mark_ticks >= 0, revs.mark_ticks + origin, revs.mark_ticks)
    start = np.where(revs.start_ticks >= 0, revs.start_ticks + origin, revs.start_ticks)
    end = np.where(revs.end_ticks >= 0, revs.end_ticks + origin, revs.end_ticks)
    return evolve(revs, mark_ticks=marks, start_ticks=start, end_ticks=end)
