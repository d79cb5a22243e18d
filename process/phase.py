"""Firing TDC of the cycles stage (docs/method.md 4, step 1): which of the two TDCs of
cylinder 1 in the trigger frame is its firing TDC.

Per indicated cylinder, the mean relative pressure over a ``PHASE_WINDOW_DEG`` window is
taken at every ``PHASE_LATTICE_DEG`` over one 720 deg stretch of the data: the window of the
highest mean holds the compression peak (fired or motored), and its contrast is that mean
minus the mean 360 deg away (gas exchange). The cylinder votes, with that contrast, for the
hypothesis (convention angle = trigger angle + 0 or + 360) whose firing TDC of the cylinder
lies within 180 deg of the peak; the mean over the indicated cylinders decides (one indicated
cylinder is enough). So the phase is right whatever the trigger's offset from the firing
TDC within +-180 deg (the trigger frame of ``crankpress tdc`` and of ``process`` estimating
the offset: an index mounted 137 deg before TDC, a tooth 0 100 deg after it), which is
every placement of the cycle there is: an offset of more than 180 deg is the other
phase of one within. It needs the first ~750 deg; a contrast below ``min_contrast_bar`` is an
error (dead channels, no compression), never a guess.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from ..conventions import CYCLE_DEG
from .cycle_store import GridBuffer, _column_mean

if TYPE_CHECKING:
    from .cycle_store import CyclesState

#: Width of the windows whose mean pressure finds the compression peak, deg.
PHASE_WINDOW_DEG = 30.0
#: Spacing of the windows' centres over the 720 deg stretch, deg (it divides 360).
PHASE_LATTICE_DEG = 5.0


class FiringTdcError(ValueError):
    """The firing TDC cannot be told from the pressure (no compression contrast)."""


def _window_mean(buf: GridBuffer, col: int, a_deg: float, b_deg: float) -> float | None:
    ia, ib = int(round(a_deg / buf.step_deg)), int(round(b_deg / buf.step_deg)) + 1
    if ia < buf.first or ib > buf.end:
        return None
    m = _column_mean(buf.store[col], ia - buf.store_first, ib - buf.store_first)
    return None if m != m else float(m)


def _peak_vote(buf: GridBuffer, col: int, start_deg: float, tdc_deg: float) -> float | None:
    """The cylinder's signed contrast over the 720 deg from ``start_deg``, bar: positive for
    phase 0, negative for 360; None where a window has a hole."""
    half = PHASE_WINDOW_DEG / 2.0
    centres = start_deg + half + PHASE_LATTICE_DEG * np.arange(int(round(CYCLE_DEG / PHASE_LATTICE_DEG)))
    means = []
    for x in centres:
        m = _window_mean(buf, col, x - half, x + half)
        if m is None:
            return None
        means.append(m)
    i = int(np.argmax(means))
    contrast = means[i] - means[(i + centres.size // 2) % centres.size]  # the same place 360 deg away
    from_tdc_deg = (centres[i] - tdc_deg + CYCLE_DEG / 2.0) % CYCLE_DEG - CYCLE_DEG / 2.0  # in -360 .. 360
    return contrast if abs(from_tdc_deg) < CYCLE_DEG / 4.0 else -contrast


def detect_phase(state: CyclesState) -> float | None:
    """The phase, deg (0.0 or 360.0), when decided; None while waiting; raises if ambiguous."""
    cfg, buf = state.config, state.fine
    tdc = state.tdc_deg  # of the indicated cylinders
    start = buf.first * buf.step_deg
    for j in range(4):  # the first hole-free 720 deg (+ a window) of the data
        a = start + CYCLE_DEG * j
        if buf.end * buf.step_deg <= a + CYCLE_DEG + PHASE_WINDOW_DEG + 1.0:
            return None
        votes = [_peak_vote(buf, c, a, tdc[c]) for c in range(state.n_cylinders)]
        if any(v is None for v in votes):
            continue  # a hole: try the next cycle
        contrast = float(np.mean([v for v in votes if v is not None]))
        if abs(contrast) < cfg.min_contrast_bar:
            raise FiringTdcError(
                f"cannot tell the firing TDC: mean pressure contrast between the compression peak and the same "
                f"angle 360 deg away {contrast:.3f} bar per cylinder (per channel: "
                f"{', '.join(f'{v:.2f}' for v in votes if v is not None)}) is below {cfg.min_contrast_bar} bar; "
                f"check the pressure channels, or record a cam signal ([edges.cam] or [sampled.cam], "
                f"docs/importing.md)")
        return 0.0 if contrast > 0 else 360.0
    raise FiringTdcError("no hole-free 720 deg stretch in the first cycles to find the firing TDC; record "
                         "a cam signal ([edges.cam] or [sampled.cam], docs/importing.md)")
