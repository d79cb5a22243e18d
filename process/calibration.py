"""Encoder calibration from a coast-down recording (docs/method.md section 3).

The degree marks are not equally spaced; each carries a fixed angular error that repeats
every revolution. On the coast-down rig (a disc of known inertia coasting to rest under
smooth friction) the 1-ppr marks are taken as exact: a spline through the 1-ppr
times predicts when each ideal 1-deg position is passed, the difference to the measured
edge time is that mark's error (converted to angle with the local speed), and the cyclic
mean over the revolutions is the calibration table. Stored as plain JSON.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import cast

import numpy as np

from .. import __version__
from ..documents import loads_json
from ..recording.blocks import CounterBlock
from ..recording.output import atomic_output
from .edges import CounterOrigin, counter_origin_from_metadata, edges_init, edges_step
from .revolutions import Revolutions, RevolutionState, revolutions_step

CALIBRATION_KIND = "crankpress.encoder_calibration"
#: How a processed recording's calibration provenance begins when it was processed without one
#: (``none (nominal 1 deg marks)``; read back by :func:`crankpress.process.dataset.crank_calibrated`).
UNCALIBRATED_PREFIX = "none"


def nominal_marks_source(ppr: int = 360) -> str:
    """The provenance of uncalibrated encoder marks, exactly ``360 / ppr`` deg apart."""
    return f"{UNCALIBRATED_PREFIX} (nominal {360.0 / ppr:g} deg marks)"

CALIBRATION_VERSION = 1
#: Degree of the spline through the 1-ppr times. The paper uses a cubic; a quintic
#: recovers the simulator's pattern 20x better (residual 0.3 % instead of 7 % of the
#: pattern RMS on the default coast-down, see docs/processing.md).
SPLINE_DEGREE = 5
#: Largest |mark angle - nominal angle| a loaded table may hold, as a fraction of the mark
#: pitch (360/ppr deg): real encoders are off by hundredths of a degree (the simulator's
#: 0.03 deg RMS); a quarter pitch (0.25 deg at 360 ppr) means a table of another encoder
#: or a broken one.
MAX_MARK_ERROR_PITCH = 0.25


class CalibrationError(ValueError):
    """A coast-down recording cannot give a calibration (too few revolutions, glitches)."""


class InconsistentCalibrationError(CalibrationError):
    """The marks scatter more between revolutions than the table they would give."""


def check_consistent(cal: EncoderCalibration) -> None:
    """Refuse a table whose marks scatter between revolutions more than the table's own RMS.

    The scatter is the RMS over marks of the per-mark standard deviation over revolutions
    (``spread_rms_deg``); a consistent coast-down repeats the pattern every revolution,
    so its scatter is well below the pattern. Raises :class:`InconsistentCalibrationError`
    saying what to check.
    """
    table_rms = float(np.std(cal.mark_deg - np.arange(cal.ppr) * (360.0 / cal.ppr)))
    if cal.spread_rms_deg > table_rms:
        raise InconsistentCalibrationError(
            f"the marks scatter {cal.spread_rms_deg:.4g} deg RMS between the {cal.revolutions_used} revolutions, "
            f"larger than the {table_rms:.4g} deg RMS table they would give; no table written. Are marks miscounted "
            "(an index on a degree mark) or revolutions glitched, is the counter timing jittery, or does the "
            "recording mix two encoders? Check the excluded revolutions (`crankpress info`) and record the "
            "coast-down again")


def table_to_json(table: LearnedTable, kind: str, version: int, array_field: str) -> str:
    """A calibration dataclass as tagged JSON (``kind``, ``version``, its fields)."""
    d = asdict(table)
    common = [f.name for f in fields(LearnedTable)]
    d = {k: d[k] for k in [k for k in d if k not in common] + common}  # own fields first
    d[array_field] = [float(v) for v in getattr(table, array_field)]
    return json.dumps({"kind": kind, "version": version, **d}, indent=1)


def save_new(path: str | Path, text: str, what: str, inputs: Iterable[str | Path] = (),
             overwrite: bool = False) -> None:
    """Write a calibration file atomically; never over one of ``inputs``, nor over an existing
    file without ``overwrite``."""
    with atomic_output(path, inputs=inputs, overwrite=overwrite, what=f"a {what} table") as tmp:
        tmp.write_text(text)


def table_fields(text: str, kind: str, version: int, what: str, origin: str) -> dict:
    """Fields of tagged calibration JSON, checked for kind and version (tags removed)."""
    try:
        d = loads_json(text)
    except json.JSONDecodeError as exc:
        raise CalibrationError(f"{origin}: not JSON ({exc}); give the {what} .json `crankpress calibrate` "
                               "wrote") from exc
    if not isinstance(d, dict):
        raise CalibrationError(f"{origin}: a JSON {type(d).__name__}, not a crankpress {what} (a JSON object); "
                               f"give the .json `crankpress calibrate` wrote")
    if d.get("kind") != kind:
        raise CalibrationError(f"{origin}: not a crankpress {what} (kind {d.get('kind')!r}); give the .json "
                               "`crankpress calibrate` wrote")
    got = d.get("version", 0)
    if not isinstance(got, int) or isinstance(got, bool) or got < 0:
        raise CalibrationError(f"{origin}: version is {got!r}; expected a whole number (this crankpress writes "
                               f"{version})")
    if got > version:
        raise CalibrationError(f"{origin}: {what} version {d['version']} is newer than this crankpress")
    d.pop("kind"), d.pop("version", None)
    return d


def read_text(path: str | Path) -> str:
    """A calibration file's text, or a CalibrationError naming the file."""
    try:
        return Path(path).read_text()
    except OSError as exc:
        raise CalibrationError(f"{path}: not readable ({exc.strerror or exc})") from exc
    except UnicodeDecodeError:
        raise CalibrationError(f"{path}: not text (binary or damaged); give a calibration .json from "
                               "`crankpress calibrate`") from None


@dataclass(frozen=True, kw_only=True)
class LearnedTable:
    """What every learned angle table (encoder marks, wheel teeth) records beside its angles.

    Keyword-only fields, so that a subclass declares its own (the angles first) before
    them; :func:`table_to_json` writes the subclass's fields first, then these.
    """

    source: str = ""
    revolutions_used: int = 0
    spread_rms_deg: float = 0.0  # RMS over marks (teeth) of the per-revolution scatter
    std_error_rms_deg: float = 0.0  # RMS over marks (teeth) of the standard error of the mean
    created_by: str = f"crankpress {__version__}"
    extra: dict = field(default_factory=dict)


def mark_error_deg(spline: Callable[..., np.ndarray], ideal_deg: np.ndarray, t_meas_s: np.ndarray) -> np.ndarray:
    """Angle error of marks measured at ``t_meas_s`` (s) whose ideal angles are ``ideal_deg``.

    The smooth motion ``spline`` (angle deg -> time s) predicts when each ideal angle is
    passed; the time difference times the local speed (deg/s) is the mark's error, deg.
    """
    t_pred = spline(ideal_deg)
    deg_per_s = 1.0 / spline(ideal_deg, 1)
    return (t_meas_s - t_pred) * deg_per_s


def mean_of_estimates(estimates: Sequence[np.ndarray]) -> tuple[np.ndarray, dict]:
    """Cyclic mean of per-revolution error estimates (deg) and its :class:`LearnedTable` statistics.

    Returns the mean per mark (not yet made zero-mean: each table centres it itself) and
    the ``revolutions_used``, ``spread_rms_deg`` and ``std_error_rms_deg`` keywords.
    """
    est = np.array(estimates)
    spread = est.std(axis=0, ddof=1)
    return est.mean(axis=0), {
        "revolutions_used": len(estimates),
        "spread_rms_deg": float(np.sqrt(np.mean(spread**2))),
        "std_error_rms_deg": float(np.sqrt(np.mean(spread**2)) / np.sqrt(len(estimates))),
    }


@dataclass(frozen=True)
class EncoderCalibration(LearnedTable):
    """True angle of every fine-track mark within a revolution.

    ``mark_deg[k]`` is the angle of mark ``k`` after the 1-ppr edge (nominally ``k``);
    interval widths ``diff(mark_deg, append=360 + mark_deg[0])`` sum to exactly 360 deg.
    """

    mark_deg: np.ndarray

    @property
    def ppr(self) -> int:
        return int(self.mark_deg.shape[0])

    @classmethod
    def nominal(cls, ppr: int = 360) -> EncoderCalibration:
        """The uncalibrated table: marks exactly ``360/ppr`` apart."""
        return cls(np.arange(ppr) * (360.0 / ppr), source=nominal_marks_source(ppr))

    def to_json(self) -> str:
        return table_to_json(self, CALIBRATION_KIND, CALIBRATION_VERSION, "mark_deg")

    def save(self, path: str | Path, *, inputs: Iterable[str | Path] = (), overwrite: bool = False) -> None:
        """Write the table as JSON (never a pickle); refuses to write over ``inputs``, or over an
        existing file without ``overwrite``."""
        save_new(path, self.to_json(), "calibration", inputs, overwrite)

    @classmethod
    def load(cls, path: str | Path, *, ppr: int | None = None) -> EncoderCalibration:
        """Read a table written by :meth:`save`, checked before use (CalibrationError naming the
        file and the fault): ``ppr`` marks when given (the recording's encoder), finite,
        increasing, each within :data:`MAX_MARK_ERROR_PITCH` of a pitch of its nominal angle."""
        d = table_fields(read_text(path), CALIBRATION_KIND, CALIBRATION_VERSION, "encoder calibration", str(path))
        try:
            d["mark_deg"] = marks = np.asarray(d["mark_deg"], dtype=np.float64)
        except (KeyError, TypeError, ValueError) as exc:
            raise CalibrationError(f"{path}: mark_deg must be a list of numbers (deg) ({exc!r}); calibrate again "
                               "with `crankpress calibrate`") from None
        check_marks(marks, ppr, str(path))
        try:
            return cls(**d)
        except TypeError as exc:
            raise CalibrationError(f"{path}: not an encoder calibration table ({exc})") from None


def check_marks(marks: np.ndarray, ppr: int | None, origin: str) -> None:
    """Refuse a mark table that cannot be right for a ``ppr`` encoder (None: any count)."""
    if marks.ndim != 1 or marks.shape[0] < 2:
        raise CalibrationError(f"{origin}: mark_deg must be a list of at least 2 angles, got shape {marks.shape}")
    n = marks.shape[0]
    if ppr is not None and n != ppr:
        raise CalibrationError(f"{origin}: {n} marks, but the recording's encoder has {ppr} per revolution; "
                               "use the table calibrated for this encoder")
    if not np.all(np.isfinite(marks)):
        raise CalibrationError(f"{origin}: mark_deg holds {int(np.sum(~np.isfinite(marks)))} non-finite values; "
                               "calibrate again with `crankpress calibrate`")
    if np.any(np.diff(marks) <= 0) or not -180 / n < marks[0] < 360 / n * 2 or marks[-1] >= 360:
        raise CalibrationError(f"{origin}: mark angles are not increasing within one revolution "
                               "(from about 0 to below 360 deg); calibrate again with `crankpress calibrate`")
    pitch = 360.0 / n
    err = np.abs(marks - np.arange(n) * pitch)
    if err.max() > MAX_MARK_ERROR_PITCH * pitch:
        k = int(err.argmax())
        raise CalibrationError(f"{origin}: mark {k} is {err[k]:.4g} deg from its nominal {k * pitch:g} deg; a table "
                               f"may differ by at most {MAX_MARK_ERROR_PITCH * pitch:g} deg "
                               f"({MAX_MARK_ERROR_PITCH:g} of the {pitch:g} deg pitch): is it of another encoder?")


def encoder_ppr(metadata: dict) -> int | None:
    """Marks per revolution of the recording's encoder (``sensors.encoder.ppr``), None if not said."""
    ppr = metadata.get("sensors", {}).get("encoder", {}).get("ppr") if isinstance(metadata, dict) else None
    return int(ppr) if isinstance(ppr, (int, float)) and not isinstance(ppr, bool) else None


def collect_revolutions(blocks: Iterable[CounterBlock], ppr: int = 360,
                        origin: CounterOrigin | None = None) -> tuple[np.ndarray, list[Revolutions], float]:
    """Run edge unwrapping and revolution indexing over counter blocks (placed by ``origin``).

    Returns ``(rev_ticks, revolutions_list, timebase_hz)``: every 1-ppr edge (int64 ticks), the
    :class:`~crankpress.process.revolutions.Revolutions` outputs in order and the counters' timebase, Hz.
    """
    e_state, r_state = edges_init(origin), RevolutionState(ppr=ppr)
    rev_ticks, outs = [], []
    timebase = None
    for block in blocks:
        e_state, edges = edges_step(e_state, block)
        timebase = edges.timebase_hz
        if edges.channel == "rev":
            rev_ticks.append(edges.ticks)
        r_state, revs = revolutions_step(r_state, edges)
        if len(revs):
            outs.append(revs)
    if timebase is None:
        raise CalibrationError("no encoder counter blocks in the recording; give a raw encoder recording of a "
                               "coast-down (`crankpress record --coast-down`)")
    return np.concatenate(rev_ticks) if rev_ticks else np.zeros(0, np.int64), outs, timebase


def calibrate_from_blocks(blocks: Iterable[CounterBlock], *, ppr: int = 360, min_speed_fraction: float = 0.5,
                          skip_first: int = 1, source: str = "", origin: CounterOrigin | None = None,
                          check: bool = True) -> EncoderCalibration:
    """Calibration table from the counter blocks of a coast-down.

    The spline is fitted only through the revolutions faster than ``min_speed_fraction``
    of the fastest: towards rest t(theta) turns singular and a spline through one knot per
    revolution fails there. Of those, the outermost (spline end conditions) and the first
    ``skip_first`` (release transient) are not used; flagged revolutions never are.
    ``origin`` places the counter trains (:func:`~.edges.counter_origin_from_metadata`);
    with ``check`` an inconsistent table is refused (:func:`check_consistent`). The
    residual to expect of the table is its ``std_error_rms_deg``.
    """
    rev_ticks, outs, timebase = collect_revolutions(blocks, ppr, origin)
    if rev_ticks.shape[0] < 6:
        raise CalibrationError(f"only {rev_ticks.shape[0]} 1-ppr edges; a coast-down needs at least 6 revolutions")
    t_rev = rev_ticks / timebase
    rev_s = np.diff(t_rev)
    fast = np.nonzero(rev_s.min() / rev_s >= min_speed_fraction)[0]
    # knots beyond the last fast revolution (the slow end, where t(theta) turns singular) are not used
    last_knot = int(fast[-1]) + 1 if fast.size else 0
    if last_knot < 6:
        raise CalibrationError(
            f"only {last_knot} revolutions above {min_speed_fraction:.0%} of the top speed; "
            "spin the coast-down disc faster or lower min_speed_fraction"
        )
    from scipy.interpolate import make_interp_spline  # calibrating only: not on the processing's import path

    knots_deg = np.arange(last_knot + 1) * 360.0
    spline = make_interp_spline(knots_deg, t_rev[: last_knot + 1], k=SPLINE_DEGREE)
    estimates = []
    for revs in outs:
        for i in range(len(revs)):
            r = int(revs.index[i])
            if not revs.valid[i] or r < skip_first or r + 1 >= last_knot:
                continue
            ideal_deg = r * 360.0 + np.arange(ppr) * (360.0 / ppr)
            estimates.append(mark_error_deg(spline, ideal_deg, revs.mark_ticks[i] / timebase))
    if len(estimates) < 3:
        raise CalibrationError(f"only {len(estimates)} usable revolutions; a calibration needs at least 3")
    error_deg, stats = mean_of_estimates(estimates)
    # A common offset of all marks cannot be told from a phase error of the index mark,
    # which is exact by assumption: the pattern is zero-mean by definition.
    mark_deg = np.arange(ppr) * (360.0 / ppr) + error_deg - error_deg.mean()
    cal = EncoderCalibration(mark_deg=mark_deg, source=source, **stats)
    if check:
        check_consistent(cal)
    return cal


def calibrate_recording(path: str | Path) -> EncoderCalibration:
    """Calibration table from a coast-down recording file."""
    from ..recording.reader import open_recording

    rec = open_recording(path)
    topics = ["/raw/encoder/rev", "/raw/encoder/deg"]
    blocks = cast("Iterator[CounterBlock]", (b for _, _, b in rec.iter_messages(topics)))
    return calibrate_from_blocks(blocks, ppr=encoder_ppr(rec.metadata) or 360, source=str(Path(path).name),
                                 origin=counter_origin_from_metadata(rec.metadata))


#: A table is refused when it makes the mark-to-mark crank acceleration this many times
#: larger (RMS) than nominal spacing does. A right table removes the marks' errors and makes
#: it smaller (or, where timing jitter dominates, leaves it within a few per cent); one of
#: another encoder adds a second pattern (1.4-1.6x measured on simulated encoders).
MAX_PLAUSIBLE_ACCELERATION_RATIO = 1.2


def acceleration_ratio(cal: EncoderCalibration, blocks: Iterable[CounterBlock], *,
                       max_revolutions: int = 40) -> tuple[float, int]:
    """How much ``cal`` changes the mark-to-mark crank acceleration of a recording.

    Over the first valid revolutions of ``blocks`` (counter blocks), the speed of each mark
    interval is ``dtheta_k / dt_k`` with nominal and with calibrated mark spacing; the
    acceleration is its first difference over time. Returns ``(rms calibrated / rms
    nominal, revolutions used)``; (nan, 0) when no valid revolution was found.
    """
    ppr = cal.ppr
    e_state, r_state = edges_init(), RevolutionState(ppr=ppr)
    ticks: list[np.ndarray] = []
    timebase = None
    for block in blocks:
        e_state, edges = edges_step(e_state, block)
        timebase = edges.timebase_hz
        r_state, revs = revolutions_step(r_state, edges)
        if len(revs):
            ticks.extend(revs.mark_ticks[i] for i in range(len(revs)) if revs.valid[i])
        if len(ticks) >= max_revolutions:
            break
    if not ticks:
        return math.nan, 0
    assert timebase is not None  # set by the block that gave the ticks
    t_s = np.stack(ticks[:max_revolutions]).astype(np.float64) / timebase  # (revs, ppr)
    nominal = np.full(ppr, 360.0 / ppr)
    calibrated = np.diff(np.asarray(cal.mark_deg, dtype=np.float64), append=360.0 + cal.mark_deg[0])
    dt = np.diff(t_s, axis=1)  # mark k -> k + 1 within a revolution (ppr - 1 intervals)
    rms = []
    for width in (nominal[:-1], calibrated[:-1]):
        w = width[None, :] / dt
        a = np.diff(w, axis=1) / (0.5 * (dt[:, 1:] + dt[:, :-1]))
        rms.append(float(np.sqrt(np.mean(a * a))))
    return rms[1] / rms[0] if rms[0] > 0 else math.nan, len(ticks[:max_revolutions])


def check_against_recording(cal: EncoderCalibration, blocks: Iterable[CounterBlock], origin: str) -> float:
    """Refuse a table that makes a recording's crank acceleration much rougher than nominal
    spacing (:data:`MAX_PLAUSIBLE_ACCELERATION_RATIO`); returns the ratio (nan: not checked)."""
    ratio, n = acceleration_ratio(cal, blocks)
    if n and ratio > MAX_PLAUSIBLE_ACCELERATION_RATIO:
        raise CalibrationError(
            f"{origin}: with this table the mark-to-mark crank acceleration of the first {n} revolutions is "
            f"{ratio:.1f}x larger (RMS) than with nominal spacing; a right table makes it smaller. Is it the table "
            "of another encoder, or of this encoder before it was remounted? Calibrate again from a coast-down "
            "of this encoder (crankpress calibrate), or process without --encoder")
    return ratio
