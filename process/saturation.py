"""ADC saturation and clipped columns: the share of a cylinder-cycle's raw samples that are
not the pressure but the end of the measuring range.

A saturated channel reads a constant where the pressure goes on rising: Pmax, IMEP and the
heat release of that cycle are wrong by an amount nobody can know. Two signatures, both
read from the raw samples of the cycle's window (-360..+360 deg), never from the resampled
trace (the cubic resampling overshoots at the corners of a flat top):

* **At the rail** (integer ADC codes): a code equal to the lowest or the highest code the
  converter can deliver (``-2**(bits-1)`` and ``2**(bits-1) - 1`` of a bipolar ADC of
  ``bits`` bits, from the recording's ``sensors.adc.bits``; the int16 limits when the bits
  are not stated). A converter delivers its end code for every input beyond it, so the
  sample is the rail and not the pressure.
* **Flat top** (any samples, also float columns of a text export or a scaled DAQ channel,
  whose range is not known): a run of at least :data:`FLAT_MIN_RUN` consecutive samples
  exactly equal to the cycle's highest sample, from which the trace falls on both sides by
  more than :data:`FLAT_DROP_QUANTA` quanta within one run length. A smooth peak that was
  only quantised cannot do that: near its maximum ``p = P - a t**2``, it stays at one code
  over a half-width ``h`` with ``a h**2 <= q`` (``q`` the quantum), so one run length
  (``2 h``) beyond the run, at ``3 h`` from the peak, it has fallen by at most ``9 q``, and
  its samples by at most ``10 q`` with the rounding; a trace clipped at ``c`` below a peak
  ``P`` falls there by ``8 (P - c)``, more than ``12 q`` once it is clipped by more than
  1.5 quanta. ``q`` is the smallest step between two consecutive samples of the window
  (one code for codes; a text column's last digit; for unquantised floats so small that
  any flat top counts). A run of two equal samples is an ordinary quantised peak.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..recording.blocks import AnalogBlock
from .coalesce import AnalogRun

__all__ = ["FLAT_MIN_RUN", "FLAT_DROP_QUANTA", "SaturationState", "adc_rails", "saturated_fraction",
           "saturation_add", "cycle_saturation"]

#: Fewest consecutive equal samples at the cycle's highest sample that can be a flat top.
FLAT_MIN_RUN = 3
#: Raw samples are held at most this long behind the newest, s: a cycle comes out of the chain a
#: coalesced run (4 s offline) and its own window (1.2 s at 100 rpm) after its first sample.
HOLD_S = 10.0
#: A flat top falls by more than this many quanta one run length beyond each of its ends;
#: a quantised smooth peak by at most 10 (module docstring).
FLAT_DROP_QUANTA = 12.0


def adc_rails(metadata: dict, dtype: np.dtype | None = None) -> tuple[int, int] | None:
    """The lowest and highest code of the recording's ADC: from ``sensors.adc.bits`` (a bipolar
    converter), else the limits of int16 codes; None for float samples (their range is not
    known: only a flat top shows them clipped)."""
    if dtype is not None and not np.issubdtype(dtype, np.integer):
        return None
    adc = (metadata.get("sensors") or {}).get("adc") or {}
    bits = adc.get("bits") if isinstance(adc, dict) else None
    if isinstance(bits, int) and not isinstance(bits, bool) and 2 <= bits <= 16:
        return -(1 << (bits - 1)), (1 << (bits - 1)) - 1
    return -(1 << 15), (1 << 15) - 1


def saturated_fraction(samples: np.ndarray, rails: tuple[int, int] | None) -> float:
    """Share of ``samples`` (one channel over one cycle, raw codes or float samples) at the ADC
    rail or on a flat top (module docstring); NaN for an empty window."""
    x = np.asarray(samples)
    n = x.shape[0]
    if not n:
        return float("nan")
    bad = np.zeros(n, dtype=bool)
    if rails is not None and np.issubdtype(x.dtype, np.integer):
        bad |= (x <= rails[0]) | (x >= rails[1])
    xf = x.astype(np.float64)
    finite = np.isfinite(xf)
    if finite.sum() > FLAT_MIN_RUN:
        top = float(np.max(xf[finite]))
        at = xf == top
        steps = np.abs(np.diff(xf))
        steps = steps[np.isfinite(steps) & (steps > 0)]
        q = float(steps.min()) if steps.size else 0.0
        edges = np.flatnonzero(np.diff(np.concatenate(([0], at.view(np.int8), [0]))))
        for a, b in zip(edges[::2], edges[1::2]):  # runs [a, b) at the top
            run = b - a
            if run < FLAT_MIN_RUN or run == n:
                continue
            left, right = a - run, b - 1 + run
            drops = [top - xf[i] for i in (left, right) if 0 <= i < n and finite[i]]
            if drops and min(drops) > FLAT_DROP_QUANTA * q:
                bad[a:b] = True
    return float(bad.mean())


@dataclass(frozen=True)
class SaturationState:
    """The raw analogue blocks the cycles still to come may need, and the ADC's rails."""

    rails: tuple[int, int] | None = None
    blocks: tuple = ()  # AnalogBlock, oldest first

    def add(self, block: AnalogBlock | AnalogRun) -> SaturationState:
        """With ``block`` (an :class:`~.coalesce.AnalogRun` adds its blocks), without those more than
        :data:`HOLD_S` older than its end (when no cycle comes out to prune them: memory stays bounded)."""
        new = tuple(block.blocks) if isinstance(block, AnalogRun) else (block,)
        end = new[-1].first_sample + len(new[-1])
        return SaturationState(self.rails, self.blocks + new).prune(end - int(HOLD_S * block.sample_rate_hz))

    def prune(self, first_sample: int) -> SaturationState:
        """Without the blocks that end before ``first_sample``."""
        keep = tuple(b for b in self.blocks if b.first_sample + len(b) > first_sample)
        return self if len(keep) == len(self.blocks) else SaturationState(self.rails, keep)

    def samples(self, channel: str, i0: int, i1: int) -> np.ndarray:
        """Raw samples ``i0 .. i1 - 1`` of ``channel`` (those that are held)."""
        parts = []
        for b in self.blocks:
            s0, s1 = max(i0, b.first_sample), min(i1, b.first_sample + len(b))
            if s1 > s0:
                parts.append(b.codes[s0 - b.first_sample:s1 - b.first_sample, b.channel_index(channel)])
        return np.concatenate(parts) if parts else np.empty(0)


def saturation_add(state: SaturationState | None, block: AnalogBlock | AnalogRun,
                   rails: tuple[int, int] | None = None) -> SaturationState:
    """``state`` with ``block`` (a fresh state with the ADC's ``rails`` when None; no rails for float
    samples)."""
    if state is None:
        dtype = (block.codes if isinstance(block, AnalogBlock) else block.blocks[0].codes).dtype
        state = SaturationState(rails if np.issubdtype(dtype, np.integer) else None)
    return state.add(block)


def cycle_saturation(state: SaturationState | None, channel: str, t_start_s: float, t_end_s: float,
                     sample_rate_hz: float) -> float:
    """Saturated share of ``channel``'s samples between two times (a cycle's window), 0 when
    nothing is held or the times are not known."""
    if state is None or not (np.isfinite(t_start_s) and np.isfinite(t_end_s) and sample_rate_hz > 0):
        return 0.0
    i0, i1 = int(np.ceil(t_start_s * sample_rate_hz)), int(np.floor(t_end_s * sample_rate_hz)) + 1
    f = saturated_fraction(state.samples(channel, i0, i1), state.rails)
    return f if f == f else 0.0
