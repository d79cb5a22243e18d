"""Firing TDC of the cycles stage (docs/method.md 4, step 1): which of the two TDCs of
cylinder 1 in the trigger frame is its firing TDC.

For both hypotheses (convention angle = trigger angle + 0 or + 360) the mean relative
pressure of every cylinder over 5..35 deg after its supposed firing TDC is compared with
the same window 360 deg later (gas exchange); the sum over the indicated cylinders
decides (one indicated cylinder is enough). It needs
the first ~750 deg; a contrast below ``min_contrast_bar`` is an error (motored or dead
channels), never a guess.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, cast

import numpy as np

from ..conventions import CYCLE_DEG
from .cycle_store import GridBuffer, _column_mean

if TYPE_CHECKING:
    from .cycle_store import CyclesState


class FiringTdcError(ValueError):
    """The firing TDC cannot be told from the pressure (no compression contrast)."""


def _window_mean(buf: GridBuffer, col: int, a_deg: float, b_deg: float) -> float | None:
    ia, ib = int(round(a_deg / buf.step_deg)), int(round(b_deg / buf.step_deg)) + 1
    if ia < buf.first or ib > buf.end:
        return None
    m = _column_mean(buf.store[col], ia - buf.store_first, ib - buf.store_first)
    return None if m != m else float(m)


def detect_phase(state: CyclesState) -> float | None:
    """The phase, deg (0.0 or 360.0), when decided; None while waiting; raises if ambiguous."""
    cfg, buf = state.config, state.fine
    tdc = state.tdc_deg  # of the indicated cylinders
    start = buf.first * buf.step_deg
    for j in range(int(start // CYCLE_DEG), int(start // CYCLE_DEG) + 4):
        diffs: list[float | None] = []
        need = 0.0
        for c in range(state.n_cylinders):
            f0 = CYCLE_DEG * j + tdc[c] % CYCLE_DEG
            f1 = CYCLE_DEG * j + (tdc[c] + 360.0) % CYCLE_DEG
            need = max(need, f0 + 35.0, f1 + 35.0)
            m0 = _window_mean(buf, c, f0 + 5.0, f0 + 35.0)
            m1 = _window_mean(buf, c, f1 + 5.0, f1 + 35.0)
            diffs.append(None if m0 is None or m1 is None else m0 - m1)
        if buf.end * buf.step_deg <= need + 1.0:
            return None
        if any(d is None for d in diffs):
            continue  # a hole: try the next cycle
        contrast = float(np.mean(cast("list[float]", diffs)))  # no None left
        if abs(contrast) < cfg.min_contrast_bar:
            raise FiringTdcError(
                f"cannot tell the firing TDC: mean firing - gas-exchange pressure contrast "
                f"{contrast:.3f} bar per cylinder (per channel: "
                f"{', '.join(f'{d:.2f}' for d in diffs)}) is below {cfg.min_contrast_bar} bar; check the pressure "
                f"channels, or record a cam signal ([edges.cam] or [sampled.cam], docs/importing.md)")
        return 0.0 if contrast > 0 else 360.0
    raise FiringTdcError("no hole-free 720 deg stretch in the first cycles to find the firing TDC; record "
                         "a cam signal ([edges.cam] or [sampled.cam], docs/importing.md)")
