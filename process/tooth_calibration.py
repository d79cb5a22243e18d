"""Per-tooth angle learning for a production wheel (60-2), from a coast-down or an overrun.

The teeth of a production wheel are not exactly ``360 / teeth`` apart (machining,
run-out); like the encoder's per-mark error the deviation is fixed and repeats every
revolution. It is learned the way :mod:`crankpress.process.calibration` learns the
encoder's, with tooth 0 (the first after the gap) in place of the 1-ppr index mark:

1. in a run of consecutive valid revolutions, a quintic spline through the tooth-0 times
   ``(360 r, t0[r])`` is the smooth motion;
2. for every other tooth ``p`` the measured time minus the spline's prediction at the
   nominal angle ``r 360 + p pitch``, times the local speed, is ``e[p] - e[0]``;
3. the mean over the revolutions is the table, made zero-mean: no timing measurement can
   tell a common offset of all teeth from a rotation of the wheel, so the wheel frame is
   defined by the mean tooth position (the interval widths sum to 360 deg; the gap
   interval is ``tooth_deg[0] + 360 - tooth_deg[57]``, nominally 3 pitches).

Segments: ``method="coast_down"`` - the engine (or wheel) coasting without combustion;
only revolutions faster than ``min_speed_fraction`` of the segment's fastest are used
(towards rest t(theta) turns singular). ``method="overrun"`` - fuel cut-off: no
combustion, but compression and the reciprocating masses still make the speed
fluctuate within a revolution. Those fluctuations repeat every engine cycle (two
revolutions); averaging over whole cycles (an even number of revolutions) cancels the
half orders (1.5, 4.5 ... on a three-cylinder), but the integer orders (3, 6 ...) look
exactly like a wheel error and stay in the table (see docs/processing.md).

Stored as plain JSON (``kind = crankpress.tooth_calibration``), never a pickle.
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..recording.blocks import Block, ToothBlock
from ..wheel import Wheel, WheelError
from .calibration import (
    SPLINE_DEGREE,
    CalibrationError,
    LearnedTable,
    mark_error_deg,
    mean_of_estimates,
    read_text,
    save_new,
    table_fields,
    table_to_json,
)
from .revolutions import Revolutions
from .teeth import teeth_init, teeth_step

__all__ = ["ToothCalibration", "learn_tooth_angles", "learn_tooth_angles_from_blocks",
           "TOOTH_CALIBRATION_KIND"]

TOOTH_CALIBRATION_KIND = "crankpress.tooth_calibration"
TOOTH_CALIBRATION_VERSION = 1
#: Largest |tooth angle - nominal| a loaded table may hold, as a fraction of the pitch: real
#: wheels are off by tenths of a degree on a 6 deg pitch; half a pitch would be another tooth.
MAX_TOOTH_ERROR_PITCH = 0.25


@dataclass(frozen=True)
class ToothCalibration(LearnedTable):
    """Learned angle of every tooth of a ``teeth - missing`` wheel.

    ``tooth_deg[p]`` is the angle of tooth ``p`` (0 = the first after the gap) in the
    wheel frame, nominally ``p * 360 / teeth``; ``tooth_deg - nominal`` is zero-mean.
    """

    tooth_deg: np.ndarray
    teeth: int = 60
    missing: int = 2
    method: str = ""  # "coast_down", "overrun" or "nominal"
    #: The wheel's :attr:`crankpress.wheel.Wheel.name`; "" = the ``teeth - missing`` wheel.
    pattern: str = ""

    @property
    def wheel(self) -> Wheel:
        """The wheel the table belongs to."""
        return Wheel.from_pattern(self.pattern) if self.pattern else Wheel.missing_tooth(self.teeth, self.missing)

    @property
    def error_deg(self) -> np.ndarray:
        """Deviation of each tooth from its nominal angle, deg."""
        if not self.pattern:
            return self.tooth_deg - np.arange(self.tooth_deg.shape[0]) * (360.0 / self.teeth)
        return self.tooth_deg - self.wheel.tooth_deg

    @classmethod
    def nominal(cls, teeth: int = 60, missing: int = 2, *, wheel: Wheel | None = None) -> ToothCalibration:
        """Teeth exactly at their nominal angles (the unlearned table)."""
        if wheel is not None and not wheel.single_gap:
            return cls(wheel.tooth_deg, wheel.positions, wheel.missing, "nominal", wheel.name,
                       source="nominal (not learned)")
        return cls(np.arange(teeth - missing) * (360.0 / teeth), teeth, missing, "nominal",
                   source="nominal (not learned)")

    def to_json(self) -> str:
        text = table_to_json(self, TOOTH_CALIBRATION_KIND, TOOTH_CALIBRATION_VERSION, "tooth_deg")
        if self.pattern:
            return text
        d = json.loads(text)  # a one-gap wheel's table is written as before the pattern existed
        d.pop("pattern")
        return json.dumps(d, indent=1)

    def save(self, path: str | Path, *, inputs: Iterable[str | Path] = (), overwrite: bool = False) -> None:
        """Write the table as JSON; refuses to write over ``inputs``, or over an existing file
        without ``overwrite``."""
        save_new(path, self.to_json(), "tooth calibration", inputs, overwrite)

    @classmethod
    def from_json(cls, text: str, origin: str = "tooth calibration") -> ToothCalibration:
        """A table written by :meth:`to_json`, checked before use (CalibrationError naming
        ``origin`` and the fault): whole ``teeth`` > ``missing`` >= 0, ``teeth - missing``
        finite, increasing tooth angles, each within :data:`MAX_TOOTH_ERROR_PITCH` of a pitch
        of its nominal angle."""
        d = table_fields(text, TOOTH_CALIBRATION_KIND, TOOTH_CALIBRATION_VERSION, "tooth calibration", origin)
        teeth, missing = d.get("teeth", 60), d.get("missing", 2)
        for name, v in (("teeth", teeth), ("missing", missing)):
            if not isinstance(v, int) or isinstance(v, bool):
                raise CalibrationError(f"{origin}: {name} is {v!r}; expected a whole number")
        if not (teeth >= 4 and 0 <= missing < teeth // 2):
            raise CalibrationError(f"{origin}: a {teeth}-{missing} wheel cannot be right; expected e.g. 60-2 or 36-1")
        nominal = np.arange(teeth - missing) * (360.0 / teeth)
        wheel_name = f"{teeth}-{missing}"
        if d.get("pattern"):
            try:
                wheel = Wheel.from_pattern(d["pattern"])
            except WheelError as exc:
                raise CalibrationError(f"{origin}: pattern: {exc}") from None
            if (wheel.positions, wheel.missing) != (teeth, missing):
                raise CalibrationError(f"{origin}: pattern {wheel.name} has {wheel.positions} positions and "
                                       f"{wheel.missing} missing, the table says {teeth} and {missing}")
            nominal, wheel_name = wheel.tooth_deg, wheel.name
        try:
            d["tooth_deg"] = tooth = np.asarray(d["tooth_deg"], dtype=np.float64)
        except (KeyError, TypeError, ValueError) as exc:
            raise CalibrationError(f"{origin}: tooth_deg must be a list of angles (deg) ({exc!r})") from None
        n, pitch = nominal.size, 360.0 / teeth
        if tooth.shape != (n,):
            raise CalibrationError(f"{origin}: {tooth.size} tooth angles; a {wheel_name} wheel has {n}")
        if not np.all(np.isfinite(tooth)):
            raise CalibrationError(f"{origin}: tooth_deg holds {int(np.sum(~np.isfinite(tooth)))} non-finite "
                               "values; calibrate again with `crankpress calibrate`")
        if np.any(np.diff(tooth) <= 0) or abs(tooth[0]) > pitch / 2 or tooth[-1] >= 360.0 - pitch:
            raise CalibrationError(f"{origin}: need {n} increasing tooth angles within one revolution")
        err = np.abs(tooth - nominal)
        if err.max() > MAX_TOOTH_ERROR_PITCH * pitch:
            k = int(err.argmax())
            raise CalibrationError(f"{origin}: tooth {k} is {err[k]:.3g} deg from its nominal {nominal[k]:g} deg; a "
                                   f"table may differ by at most {MAX_TOOTH_ERROR_PITCH * pitch:g} deg "
                                   f"({MAX_TOOTH_ERROR_PITCH:g} of the pitch): is it of another wheel?")
        try:
            return cls(**d)
        except TypeError as exc:
            raise CalibrationError(f"{origin}: not a tooth calibration table ({exc})") from None

    @classmethod
    def load(cls, path: str | Path) -> ToothCalibration:
        return cls.from_json(read_text(path), str(path))


def _segments(revolutions):
    """Runs of consecutive valid revolutions: list of (index, start, marks, end) arrays."""
    idx, start, end, marks = [], [], [], []
    for revs in revolutions:
        ok = np.asarray(revs.valid, bool) & (revs.mark_ticks >= 0).all(axis=1)  # every tooth seen
        idx.append(revs.index[ok]), start.append(revs.start_ticks[ok])
        end.append(revs.end_ticks[ok]), marks.append(revs.mark_ticks[ok])
    if not idx:
        return []
    idx, start, end = np.concatenate(idx), np.concatenate(start), np.concatenate(end)
    marks = np.concatenate(marks)
    cut = np.nonzero(np.diff(idx) != 1)[0] + 1
    bounds = np.concatenate([[0], cut, [idx.shape[0]]])
    return [(idx[a:b], start[a:b], marks[a:b], end[a:b]) for a, b in zip(bounds[:-1], bounds[1:])]


def learn_tooth_angles(revolutions: Iterable[Revolutions], timer_hz: float, *, method: str = "coast_down",
                       teeth: int = 60, missing: int = 2, min_speed_fraction: float = 0.5,
                       skip_first: int = 1, whole_cycles: bool | None = None,
                       min_revolutions: int = 4, source: str = "", wheel: Wheel | None = None) -> ToothCalibration:
    """Learn the tooth angles from the revolutions of a coast-down or overrun segment.

    Parameters
    ----------
    revolutions : iterable of Revolutions
        Outputs of :func:`crankpress.process.teeth.teeth_step` (flagged ones are skipped).
    timer_hz : float
        Tooth timer frequency, Hz.
    method : {"coast_down", "overrun"}
        Stored with the table; ``"overrun"`` defaults ``whole_cycles`` to True.
    min_speed_fraction : float
        Only revolutions at least this fraction of a segment's fastest are fitted.
    skip_first : int
        Revolutions not used at the start of each segment (spline end, release); the
        last one of a segment never is.
    whole_cycles : bool, optional
        Use an even number of revolutions per segment (cancels the half engine orders of
        a four-stroke). Default: True for ``"overrun"``, False for ``"coast_down"``.
    min_revolutions : int
        Fewer usable revolutions in total is a :class:`CalibrationError`.
    wheel : Wheel, optional
        The wheel (its tooth angles are the nominal ones); default the ``teeth - missing`` one.

    Returns
    -------
    ToothCalibration
    """
    from scipy.interpolate import make_interp_spline  # calibrating only: not on the processing's import path

    if method not in ("coast_down", "overrun"):
        raise ValueError(f"method must be 'coast_down' or 'overrun', not {method!r}")
    whole = (method == "overrun") if whole_cycles is None else bool(whole_cycles)
    multi = wheel is not None and not wheel.single_gap
    n_rev = teeth - missing
    pitch = 360.0 / teeth
    nominal = np.arange(n_rev) * pitch
    if multi:
        assert wheel is not None
        teeth, missing, nominal = wheel.positions, wheel.missing, wheel.tooth_deg
    estimates = []
    for idx, start, marks, end in _segments(revolutions):
        if idx.shape[0] < 4:
            continue
        knots_t = np.concatenate([start, end[-1:]]) / timer_hz
        rev_s = np.diff(knots_t)
        ok = rev_s.min() / rev_s >= min_speed_fraction
        last_knot = int(ok.size if ok.all() else np.argmin(ok))  # the leading fast run
        if last_knot < 4:
            continue
        k = SPLINE_DEGREE if last_knot > SPLINE_DEGREE else 3
        spline = make_interp_spline(np.arange(last_knot + 1) * 360.0,
                                                      knots_t[: last_knot + 1], k=k)
        use = [j for j in range(idx.shape[0]) if j >= skip_first and j + 1 < last_knot]
        if whole and len(use) % 2:
            use = use[:-1]
        for j in use:
            estimates.append(mark_error_deg(spline, j * 360.0 + nominal, marks[j] / timer_hz))
    if len(estimates) < min_revolutions:
        raise CalibrationError(
            f"only {len(estimates)} usable revolutions for the tooth angles; need at least "
            f"{min_revolutions} consecutive valid revolutions of smooth, non-fired motion")
    err, stats = mean_of_estimates(estimates)
    err -= err.mean()
    return ToothCalibration(
        tooth_deg=nominal + err, teeth=teeth, missing=missing, method=method,
        pattern=wheel.name if multi and wheel is not None else "", source=source, **stats,
        extra={"whole_cycles": whole, "spline_degree": SPLINE_DEGREE})


def learn_tooth_angles_from_blocks(blocks: Iterable[Block], **kwargs: Any) -> ToothCalibration:
    """:func:`learn_tooth_angles` over the ToothBlocks of one stream (others are ignored)."""
    state, outs, timer_hz = None, [], None
    for block in blocks:
        if not isinstance(block, ToothBlock):
            continue
        if state is None:
            if block.pattern:
                kwargs.setdefault("wheel", block.wheel)
            wheel = kwargs.get("wheel")
            state = (teeth_init(wheel=wheel) if wheel is not None else
                     teeth_init(kwargs.get("teeth", 60), kwargs.get("missing", 2)))
        state, revs = teeth_step(state, block)
        timer_hz = block.timer_hz
        if len(revs):
            outs.append(revs)
    if state is None:
        raise CalibrationError("no tooth blocks in the input")
    assert timer_hz is not None  # set with state
    return learn_tooth_angles(outs, timer_hz, **kwargs)
