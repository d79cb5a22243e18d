"""The cycle phase from a cam signal (tooth path): which revolution holds the firing TDC of cylinder 1.

A crank wheel turns twice per engine cycle, so its angles tell a TDC of cylinder 1 but not
whether it is the firing one (:mod:`.phase` tells it from the pressure). A cam signal (a
half-moon or a single tooth on the camshaft, one edge of the used polarity per cycle) does:
its edge lies ``edge_deg`` after the firing TDC of cylinder 1 (the mapping's
``[edges.cam] edge_deg``, stored in the recording's ``sensors.cam``). The first cam edge
that falls inside a valid revolution is put at its trigger-frame angle ``theta`` (the tooth
map's angles, interpolated between the teeth around it), and the phase is the one of 0 and
360 deg that brings ``theta + phase`` within 180 deg of ``edge_deg`` modulo 720. When the
recording has a cam, the cam decides; the pressure is not asked.

The cam's ticks count from the recording's t = 0 with the tooth timer's resolution (the
importer writes both so), so they compare directly with the teeth on the ADC's time base.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..conventions import CYCLE_DEG
from ..recording.blocks import CounterBlock
from .edges import _unwrap
from .revolutions import Revolutions
from .state import evolve

__all__ = ["CamConfig", "CamState", "cam_from_metadata", "cam_edges", "cam_revolutions", "cam_phase_deg"]


@dataclass(frozen=True)
class CamConfig:
    """A recording's cam signal: its channel (``/raw/encoder/<channel>``) and the crank angle of
    its edge after the firing TDC of cylinder 1, deg."""

    channel: str
    edge_deg: float


def cam_from_metadata(metadata: dict) -> CamConfig | None:
    """The cam of a recording's ``sensors.cam`` section; None without one or without ``edge_deg``."""
    sensors = metadata.get("sensors", {})
    cam = sensors.get("cam") if isinstance(sensors, dict) else None
    if not isinstance(cam, dict) or cam.get("edge_deg") is None:
        return None
    return CamConfig(str(cam.get("channel", "cam")), float(cam["edge_deg"]))


@dataclass(frozen=True)
class CamState:
    """Cam edges not yet placed (s from t = 0) and the valid revolutions seen so far (kept
    only until the phase is decided)."""

    pending: tuple = ()
    revolutions: tuple = ()  # (revolution, tooth ticks (-1: none), end ticks)
    origin_raw: int | None = None
    last_raw: int = 0
    last_ticks: int = 0
    phase_deg: float | None = None
    theta_deg: float | None = None  # trigger-frame angle of the deciding cam edge


def cam_edges(state: CamState, block: CounterBlock) -> CamState:
    """Add a cam block's edges (unwrapped, s from t = 0)."""
    if state.phase_deg is not None or not len(block.ticks):
        return state
    raw = np.ascontiguousarray(block.ticks)
    if state.origin_raw is None:
        origin = int(raw[0])
        prev_raw, last = origin, int(np.floor(block.time_s * block.timebase_hz))
    else:
        origin, prev_raw, last = state.origin_raw, state.last_raw, state.last_ticks
    ticks = np.empty(raw.size, np.int64)
    last_raw, last_ticks = _unwrap(raw, np.int64(prev_raw), np.int64(last), np.int64(1) << block.bits, ticks)
    return evolve(state, pending=state.pending + tuple((ticks / block.timebase_hz).tolist()), origin_raw=origin,
                  last_raw=int(last_raw),
                  last_ticks=int(last_ticks))


def cam_revolutions(state: CamState, revs: Revolutions) -> CamState:
    """Keep the valid revolutions (on the ADC time base) until the phase is decided."""
    if state.phase_deg is not None or not len(revs):
        return state
    kept = tuple((int(r), m.copy(), int(e)) for r, m, e, ok in
                 zip(revs.index, revs.mark_ticks, revs.end_ticks, revs.valid) if ok and e >= 0)
    return evolve(state, revolutions=state.revolutions + kept)


def cam_phase_deg(state: CamState, config: CamConfig, mark_deg: np.ndarray, timer_hz: float) -> CamState:
    """Decide the phase from the first cam edge inside a kept revolution (``mark_deg``: the
    tooth angles in the trigger frame, NaN for a tooth left out; ``timer_hz``: the teeth's
    timer); unchanged while none is."""
    if state.phase_deg is not None or not state.pending or not state.revolutions:
        return state
    for t_cam in state.pending:
        c = t_cam * timer_hz
        for r, marks, end in state.revolutions:
            ok = (marks >= 0) & np.isfinite(mark_deg)
            if not ok.any() or not marks[ok][0] <= c < end:
                continue
            ang = np.concatenate([360.0 * r + mark_deg[ok], [360.0 * (r + 1) + mark_deg[np.isfinite(mark_deg)][0]]])
            theta = float(np.interp(c, np.concatenate([marks[ok], [end]]).astype(np.float64), ang))
            d = (theta - config.edge_deg) % CYCLE_DEG  # 0 (phase 0) or 360 (phase 360), give or take the error
            phase = 0.0 if min(d, CYCLE_DEG - d) <= 180.0 else 360.0
            return evolve(state, phase_deg=phase, theta_deg=theta, pending=(), revolutions=())
    return state
