"""A crank wheel (60-2 by default, any :class:`~crankpress.wheel.Wheel`) and an "ECU" that
streams its tooth times over CAN.

The wheel sits on the simulated crank (:class:`~crankpress.acquire.sim.testbed.SimTestBed`):
tooth positions every ``360 / teeth`` deg, ``missing`` of them left out to form the gap (or
the layout of ``pattern``, e.g. ``"36-2-1"``); tooth 0 - the first tooth after the
reference gap - sits at ``first_tooth_deg`` in the convention frame. The ECU latches every
tooth with its own free-running timer and sends
the frames of docs/can-frame-layout.md (:mod:`crankpress.acquire.can_frames`).

The tooth times come from the test bed's ground-truth kinematics (1 deg true-angle grid,
cubic Hermite in angle with ``dt/dtheta = 1/omega``; exact when the teeth lie on whole
degrees, as with the defaults), so running the ECU leaves the test bed's own blocks
untouched. Faults (dropped, duplicated, swapped frames) are injected on purpose by
:func:`inject_faults`, which also returns what a receiver must report.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from crankpress.acquire.can_frames import CLASSIC_TEETH, FrameLayout, StatusInfo, pack_classic, pack_fd, pack_status
from crankpress.recording.blocks import TruthKinematics
from crankpress.wheel import Wheel

if TYPE_CHECKING:
    import can

    from .testbed import SimTestBed

__all__ = ["ToothWheelConfig", "EcuConfig", "SimEcu", "tooth_times_from_truth",
           "constant_speed_tooth_times", "inject_faults"]


@dataclass(frozen=True)
class ToothWheelConfig:
    """Crank tooth wheel: ``teeth`` positions, ``missing`` left out for the gap; or ``pattern``
    (a :mod:`crankpress.wheel` pattern string such as ``"36-2-1"``), which sets both."""

    teeth: int = 60
    missing: int = 2
    #: Convention-frame angle of position 0 (the first tooth after the gap), deg.
    first_tooth_deg: float = 78.0
    pattern: str = ""

    def __post_init__(self):
        if self.pattern:
            w = Wheel.from_pattern(self.pattern)
            object.__setattr__(self, "teeth", w.positions)
            object.__setattr__(self, "missing", w.missing)

    @property
    def wheel(self) -> Wheel:
        """The wheel (:class:`~crankpress.wheel.Wheel`)."""
        return Wheel.from_pattern(self.pattern) if self.pattern else Wheel.missing_tooth(self.teeth, self.missing)

    def present(self) -> np.ndarray:
        """Positions (0-based) that carry a tooth."""
        return np.asarray(self.wheel.present, np.int64)


@dataclass(frozen=True)
class EcuConfig:
    """The tooth-capturing ECU and its CAN output."""

    #: Timer frequency, Hz (an integer: it travels in the status frame).
    timer_hz: int = 10_000_000
    #: Timer value at t = 0; -1 = drawn from the seed.
    start_ticks: int = -1
    #: Teeth per CAN FD frame (classic frames always carry two).
    fd_teeth: int = 8
    #: Delay from the last tooth of a frame to its transmission, s.
    latency_s: float = 40e-6
    #: Host clock at t = 0 (frame timestamps), s.
    epoch_s: float = 1_700_000_000.0
    seed: int = 0


def tooth_times_from_truth(truth_blocks: Iterable[TruthKinematics],
                           wheel: ToothWheelConfig) -> tuple[np.ndarray, np.ndarray]:
    """Tooth times from ground-truth kinematics on a 1 deg grid.

    Parameters
    ----------
    truth_blocks : iterable of TruthKinematics
        Consecutive blocks of one run.
    wheel : ToothWheelConfig

    Returns
    -------
    t_s : ndarray float64 (n,)
        Time of each tooth inside the grid, s after the trigger.
    position : ndarray int64 (n,)
        Tooth number of each tooth (0 = first after the reference gap; on a one-gap wheel its
        pitch position).
    """
    blocks = [b for b in truth_blocks if isinstance(b, TruthKinematics)]
    theta = np.concatenate([b.theta0_deg + b.step_deg * np.arange(len(b)) for b in blocks])
    t = np.concatenate([b.t_s for b in blocks])
    om = np.concatenate([b.omega_rad_s for b in blocks])
    pitch = 360.0 / wheel.teeth
    k0 = math.ceil((theta[0] - wheel.first_tooth_deg) / pitch)
    k1 = math.floor((theta[-1] - wheel.first_tooth_deg) / pitch)
    k, tooth = _teeth_of(np.arange(k0, k1 + 1), wheel)
    ang = wheel.first_tooth_deg + pitch * k
    i = np.clip(np.searchsorted(theta, ang, side="right") - 1, 0, theta.size - 2)
    h = (theta[i + 1] - theta[i]) * math.pi / 180.0
    s = (ang - theta[i]) / (theta[i + 1] - theta[i])
    h00, h10 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s
    h01, h11 = -2 * s**3 + 3 * s**2, s**3 - s**2
    ts = h00 * t[i] + h10 * h / om[i] + h01 * t[i + 1] + h11 * h / om[i + 1]
    return ts, tooth


def _teeth_of(k: np.ndarray, wheel: ToothWheelConfig) -> tuple[np.ndarray, np.ndarray]:
    """The pitch counts ``k`` (0 = tooth 0 of revolution 0) that carry a tooth, and their tooth numbers."""
    number = np.full(wheel.teeth, -1, np.int64)
    number[wheel.present()] = np.arange(wheel.present().size)
    tooth = number[np.mod(k, wheel.teeth)]
    return k[tooth >= 0], tooth[tooth >= 0]


def constant_speed_tooth_times(speed_rpm: float, revolutions: int,
                               wheel: ToothWheelConfig) -> tuple[np.ndarray, np.ndarray]:
    """Tooth times (s) and tooth numbers of a wheel at constant speed, from t = 0."""
    pitch_s = 60.0 / speed_rpm / wheel.teeth
    k, tooth = _teeth_of(np.arange(revolutions * wheel.teeth), wheel)
    return k * pitch_s, tooth


class SimEcu:
    """Turns tooth times into the CAN frames of the tooth-stream layout.

    Parameters
    ----------
    t_s, position : ndarray
        Tooth times (s) and tooth numbers, e.g. from :func:`tooth_times_from_truth`; the gap
        flag goes with every tooth after a gap (:attr:`crankpress.wheel.SyncTables.event`).
    wheel, ecu : configs
    layout : FrameLayout
        Identifiers and variant (classic or FD).
    """

    def __init__(self, t_s: np.ndarray, position: np.ndarray, *, wheel: ToothWheelConfig | None = None,
                 ecu: EcuConfig | None = None, layout: FrameLayout | None = None) -> None:
        self.wheel = wheel or ToothWheelConfig()
        self.ecu = ecu = ecu or EcuConfig()
        self.layout = layout or FrameLayout()
        self.t_s = np.asarray(t_s, dtype=np.float64)
        self.position = np.asarray(position)
        rng = np.random.default_rng(ecu.seed)
        drawn = int(rng.integers(0, 2**32))
        start = ecu.start_ticks if ecu.start_ticks >= 0 else drawn
        # the device's 32-bit timer; classic frames carry its low 24 bits
        self.ticks = ((np.floor(self.t_s * ecu.timer_hz).astype(np.int64) + start)
                      % (1 << 32)).astype(np.uint64)
        self.gap = self.wheel.wheel.sync_tables.event[self.position].astype(bool)

    @classmethod
    def from_testbed(cls, testbed: SimTestBed, **kwargs: Any) -> SimEcu:
        """Run ``testbed`` (a SimTestBed in test-point mode) and take its crank's teeth."""
        wheel = kwargs.get("wheel") or ToothWheelConfig()
        t, pos = tooth_times_from_truth(testbed.blocks(), wheel)
        return cls(t, pos, **kwargs)

    def status(self) -> StatusInfo:
        return StatusInfo(self.ecu.timer_hz, self.layout.bits, self.wheel.teeth, self.wheel.missing)

    def frames(self) -> list:
        """Every frame the ECU sends, in order, as ``can.Message`` with device-derived
        timestamps (status first, then again after each frame holding a gap tooth)."""
        lay, ecu = self.layout, self.ecu
        n_per = ecu.fd_teeth if lay.fd else CLASSIC_TEETH
        status = pack_status(self.status())
        out = [self._msg(lay.status_id, status, ecu.epoch_s, fd=False)]
        seq = 0
        for a in range(0, self.t_s.size, n_per):
            b = min(a + n_per, self.t_s.size)
            ticks, gaps = self.ticks[a:b], self.gap[a:b].tolist()
            if lay.fd:
                data = pack_fd(seq, a, ticks, gaps)
            else:
                data = pack_classic(seq, ticks.tolist(), gaps)
            ts = ecu.epoch_s + float(self.t_s[b - 1]) + ecu.latency_s
            out.append(self._msg(lay.tooth_id, data, ts, fd=lay.fd))
            seq = (seq + 1) % 256
            if any(gaps):
                out.append(self._msg(lay.status_id, status, ts + 20e-6, fd=False))
        return out

    def _msg(self, arb, data, ts, fd):
        import can  # python-can imports asammdf and pandas when installed: a second, only when frames are made

        return can.Message(timestamp=ts, arbitration_id=arb, is_extended_id=self.layout.extended,
                           data=data, is_fd=fd, bitrate_switch=fd, channel=None)

    def send(self, bus: can.BusABC, frames: Sequence[can.Message] | None = None) -> int:
        """Send ``frames`` (default :meth:`frames`) on a python-can bus; returns the count.

        The frames go out back to back (faster than real time); on a ``virtual`` bus
        created with ``preserve_timestamps=True`` their timestamps are kept.
        """
        frames = self.frames() if frames is None else frames
        for msg in frames:
            bus.send(msg)
        return len(frames)


def inject_faults(frames: list[can.Message], *, tooth_id: int, n_drop: int = 0, n_duplicate: int = 0,
                  n_swap: int = 0, seed: int = 0, spacing: int = 12) -> tuple[list[can.Message], dict]:
    """Drop, duplicate and swap tooth frames on purpose.

    Faults hit distinct tooth frames at least ``spacing`` frames apart (so each one is
    identifiable), drawn from ``seed``. Status frames are left alone.

    Returns
    -------
    frames : list of can.Message
        The faulty stream.
    expected : dict
        What a receiver must report: ``lost_frames``, ``duplicate_frames``,
        ``out_of_order_frames`` counts.
    """
    idx = [i for i, m in enumerate(frames) if m.arbitration_id == tooth_id]
    n_f = n_drop + n_duplicate + n_swap
    slots = np.arange(2, len(idx) - 2, spacing)
    if slots.size < n_f:
        raise ValueError(f"{n_f} faults need {n_f * spacing} tooth frames, have {len(idx)}")
    rng = np.random.default_rng(seed)
    chosen = rng.choice(slots, n_f, replace=False)
    kinds = ["drop"] * n_drop + ["dup"] * n_duplicate + ["swap"] * n_swap
    action = {idx[int(s)]: k for s, k in zip(chosen, kinds)}
    out, i = [], 0
    while i < len(frames):
        kind = action.get(i)
        if kind == "drop":
            pass
        elif kind == "dup":
            out += [frames[i], frames[i]]
        elif kind == "swap":  # this tooth frame and the next one trade places
            j = next(j for j in idx if j > i)
            out += [frames[j]] + frames[i:j]
            i = j
        else:
            out.append(frames[i])
        i += 1
    expected = {"lost_frames": n_drop, "duplicate_frames": n_duplicate,
                "out_of_order_frames": n_swap}
    return out, expected
