"""Crank wheels: which pitch positions carry a tooth, and which tooth is tooth 0.

A crank wheel has ``positions`` equally spaced pitch positions per revolution (36 on a
36-2-1 wheel, pitch 10 deg); :attr:`Wheel.present` lists the positions that carry a tooth.
The interval *into* tooth ``p`` is ``present[p] - present[p - 1]`` pitches (cyclic), and
its *interval ratio* is that interval over the one before it: 1 along a run of teeth,
``m + 1`` into the first tooth after a gap of ``m`` missing teeth after a full pitch.

**Tooth 0** (the rule, defined here only): the tooth with the largest interval ratio -
the first tooth after the *reference gap*, the longest gap after a full pitch; among
equal ones, the one followed by the most teeth before the next irregular interval, then
the one whose interval sequence from it is the largest (lexicographically). On a 60-2 or
36-1 wheel that is the first tooth after the gap, as it always was; positions are
counted from it (``present[0] == 0``).

A wheel is *phase-unique* when its interval sequence has no rotational symmetry and
tooth 0 can be told from every other tooth that follows a gap by its interval ratio and
the number of teeth since the previous gap (what the synchronisation of
:mod:`crankpress.process.teeth` sees); :class:`Wheel` refuses any other with a
:class:`WheelError`.

Ways to state a wheel (:func:`parse_wheel`):

* ``teeth`` / ``missing`` (:meth:`Wheel.missing_tooth`): one gap, e.g. 60-2, 36-1;
* a pattern string (:meth:`Wheel.from_pattern`):

  - ``"60-2"``, ``"36-1"``: one gap;
  - ``"36-2-2-2"`` (alias ``"36-2-2-2 H4"``): 13 teeth, gap of 2, 16 teeth, gap of 2, 1 tooth,
    gap of 2 (30 teeth); ``"36-2-2-2 H6"``: 19 / 10 / 1 teeth between the gaps;
  - ``"36-2-1"`` (Mitsubishi 4B11) and any other ``"N-a-b..."``: gaps of ``a``, ``b`` ...
    missing teeth whose first missing positions are spaced evenly, ``N / k`` pitches
    apart (rounded down): on a 36-2-1, 16 teeth after the gap of 2, the gap of 1
    half a revolution after the gap of 2, then 17 teeth (33 teeth);
  - ``"12+1"``: 12 teeth plus one extra sync tooth halfway between two of them (24
    half-pitch positions, 13 teeth);
  - an explicit map, one character per pitch position: ``x`` a tooth, ``.`` none, e.g.
    ``"xxxxxxxxxxxxx..xxxxxxxxxxxxxxxx..x.."`` is the H4 wheel;
* a list of tooth angles, deg (:meth:`Wheel.from_tooth_angles`): put on the coarsest
  grid of whole pitch positions (at most :data:`MAX_POSITIONS` per revolution) that holds
  every angle within :data:`ANGLE_TOLERANCE_DEG`.

:attr:`Wheel.name` re-parses to the same wheel (``Wheel.from_pattern(w.name) == w``), so it
is what a recording stores (``ToothBlock.pattern``) and messages show.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass
from fractions import Fraction
from functools import cached_property

import numpy as np

__all__ = ["Wheel", "WheelError", "SyncTables", "parse_wheel", "NAMED_LAYOUTS", "MAX_POSITIONS",
           "ANGLE_TOLERANCE_DEG", "EVENT_RATIO"]

#: Largest number of pitch positions a wheel may have (0.5 deg pitch).
MAX_POSITIONS = 720
#: How far a stated tooth angle may lie from its grid position, deg.
ANGLE_TOLERANCE_DEG = 0.01
#: An interval ratio at least this large marks a tooth after a gap (an *event* the
#: synchronisation looks for); smaller ones are checked as ordinary teeth.
EVENT_RATIO = 1.5

#: Layouts known by name: runs of teeth and the gaps after them, from the reference gap on
#: (``(teeth, missing), ...``).
NAMED_LAYOUTS: dict[str, tuple[tuple[int, int], ...]] = {
    "36-2-2-2": ((16, 2), (1, 2), (13, 2)),  # H4: 13 / 16 / 1 teeth between gaps of 2
    "36-2-2-2 H6": ((10, 2), (1, 2), (19, 2)),  # H6: 19 / 10 / 1
}
_ALIASES = {"36-2-2-2 h4": "36-2-2-2", "36-2-2-2 h6": "36-2-2-2 H6", "36-2-2-2-h6": "36-2-2-2 H6"}


class WheelError(ValueError):
    """A wheel that cannot be (a pattern not understood, a symmetric wheel)."""


@dataclass(frozen=True)
class SyncTables:
    """What the teeth kernel needs to know of a wheel, per tooth ``p`` (arrays of length
    :attr:`Wheel.n_teeth`); built once by :attr:`Wheel.sync_tables`."""

    #: Expected interval ratio into each tooth.
    ratio: np.ndarray
    #: 1 where the tooth follows a gap as the interval ratio sees it (ratio >= EVENT_RATIO):
    #: the device flags it, the ratio exceeds :attr:`threshold`.
    event: np.ndarray
    #: 1 beside an irregular interval (the tooth before it, and the two after it): the wider
    #: tolerance of real wheels applies there.
    wide: np.ndarray
    #: Per event: the index into :attr:`class_ratio` of its expected ratio (-1: no event).
    event_class: np.ndarray
    #: Per event: teeth since the previous event (-1: no event).
    event_count: np.ndarray
    #: The distinct expected ratios of the events, ascending.
    class_ratio: np.ndarray
    #: Whether tooth 0 needs the count since the previous event to be told apart.
    need_count: bool
    #: Ratio threshold between an event and an ordinary tooth.
    threshold: float
    #: Interval ratio into tooth 0 when the last tooth before it gave no edge.
    beside_ratio: float


def _intervals(positions: int, present: Sequence[int]) -> np.ndarray:
    """Interval into each present tooth, pitches (cyclic)."""
    p = np.asarray(present, np.int64)
    return np.diff(np.concatenate([[p[-1] - positions], p]))


def _rotation_key(iv: np.ndarray, k: int) -> tuple:
    """Order of the candidates for tooth 0 (larger wins): interval ratio, teeth until the
    next irregular interval, then the interval sequence from it."""
    n = iv.size
    nominal = _nominal(iv)
    run = 1
    while run < n and iv[(k + run) % n] == nominal:
        run += 1
    return (Fraction(int(iv[k]), int(iv[k - 1])), run, tuple(np.roll(iv, -k).tolist()))


def _nominal(iv: np.ndarray) -> int:
    """The most common interval (the wheel's pitch between ordinary teeth)."""
    vals, counts = np.unique(iv, return_counts=True)
    return int(vals[np.argmax(counts)])


@dataclass(frozen=True)
class Wheel:
    """A crank wheel: ``positions`` pitch positions, teeth at ``present`` (tooth 0 first, at 0).

    Build it with a constructor (:meth:`missing_tooth`, :meth:`from_pattern`,
    :meth:`from_tooth_angles`, :meth:`from_layout`, or :func:`parse_wheel`); they rotate
    the layout so tooth 0 follows the rule of this module and check phase-uniqueness.
    """

    positions: int
    present: tuple[int, ...]
    name: str

    # ---- constructors ------------------------------------------------------------------
    @classmethod
    def missing_tooth(cls, teeth: int = 60, missing: int = 2) -> Wheel:
        """A ``teeth - missing`` wheel with one gap (60-2, 36-1): teeth at positions
        ``0 .. teeth - missing - 1``."""
        if isinstance(teeth, bool) or isinstance(missing, bool) or int(teeth) != teeth or int(missing) != missing:
            raise WheelError(f"teeth and missing must be whole numbers, got {teeth!r}, {missing!r}")
        teeth, missing = int(teeth), int(missing)
        if not (teeth >= 8 and 1 <= missing <= teeth // 4):
            raise WheelError(f"a {teeth}-{missing} wheel cannot be right: need teeth >= 8 and "
                             "1 <= missing <= teeth / 4")
        return cls(teeth, tuple(range(teeth - missing)), f"{teeth}-{missing}")

    @classmethod
    def from_layout(cls, positions: int, present: Sequence[int], name: str | None = None) -> Wheel:
        """The wheel with teeth at the pitch positions ``present`` (any rotation) of ``positions``;
        rotated so that tooth 0 follows the module's rule; refused if not phase-unique."""
        positions = int(positions)
        pres = sorted({int(p) % positions for p in present}) if positions > 0 else []
        if not 2 <= positions <= MAX_POSITIONS or len(pres) < 4:
            raise WheelError(f"a wheel needs 2..{MAX_POSITIONS} pitch positions and at least 4 teeth, "
                             f"got {len(pres)} teeth on {positions} positions")
        if len(pres) != len(list(present)):
            raise WheelError("two teeth of the wheel lie on the same pitch position")
        iv = _intervals(positions, pres)
        n = iv.size
        for d in range(1, n):
            if n % d == 0 and np.array_equal(np.roll(iv, d), iv):
                raise WheelError(
                    f"the wheel {name or _map_string(positions, pres)} is symmetric: its pattern of gaps "
                    f"repeats every {d} teeth, so no tooth 0 can be told within a revolution "
                    "(such a wheel needs a cam signal for the phase, and is not supported)")
        k0 = max(range(n), key=lambda k: _rotation_key(iv, k))
        start = pres[k0]
        rotated = tuple(sorted((p - start) % positions for p in pres))
        wheel = cls(positions, rotated, "")
        tables = wheel.sync_tables  # refuses a wheel whose tooth 0 cannot be found
        del tables
        return cls(positions, rotated, name or wheel._canonical_name())

    @classmethod
    def from_pattern(cls, text: str) -> Wheel:
        """A wheel from a pattern string (the module's list: ``"60-2"``, ``"36-2-1"``,
        ``"36-2-2-2"``, ``"36-2-2-2 H6"``, ``"12+1"``, or an ``x``/``.`` map)."""
        if not isinstance(text, str):
            raise WheelError(f"a wheel pattern is a string such as '60-2' or '36-2-1', got {text!r}")
        s = " ".join(text.strip().split())
        key = _ALIASES.get(s.lower(), s)
        if key in NAMED_LAYOUTS:
            return cls._from_runs(NAMED_LAYOUTS[key], key)
        if re.fullmatch(r"[x.]+", s):
            return cls.from_layout(len(s), [i for i, ch in enumerate(s) if ch == "x"], s)
        m = re.fullmatch(r"(\d+)\+1", s)
        if m:
            n = int(m.group(1))
            if n < 3:
                raise WheelError(f"wheel pattern {text!r}: need at least 3 teeth besides the extra one")
            return cls.from_layout(2 * n, [2 * i for i in range(n)] + [1], f"{n}+1")
        m = re.fullmatch(r"(\d+)((?:-\d+)+)", s)
        if not m:
            raise WheelError(
                f"wheel pattern {text!r} not understood; expected e.g. '60-2', '36-1', '36-2-1', '36-2-2-2', "
                "'36-2-2-2 H6', '12+1', or a map of 'x' (tooth) and '.' (no tooth) per pitch position")
        n = int(m.group(1))
        gaps = [int(g) for g in m.group(2).split("-")[1:]]
        if len(gaps) == 1:
            return cls.missing_tooth(n, gaps[0])
        if any(g < 1 for g in gaps) or sum(gaps) > n // 2:
            raise WheelError(f"wheel pattern {text!r}: every gap needs >= 1 missing tooth and at most half "
                             "the positions may be missing")
        starts = [j * n // len(gaps) for j in range(len(gaps))]
        missing = {(a + i) % n for a, g in zip(starts, gaps) for i in range(g)}
        for a, b, g in zip(starts, starts[1:] + [starts[0] + n], gaps):
            if a + g >= b:
                raise WheelError(f"wheel pattern {text!r}: the gaps leave no tooth between them")
        return cls.from_layout(n, [p for p in range(n) if p not in missing], s)

    @classmethod
    def _from_runs(cls, runs, name):
        pres, pos = [], 0
        for teeth, gap in runs:
            pres += list(range(pos, pos + teeth))
            pos += teeth + gap
        return cls.from_layout(pos, pres, name)

    @classmethod
    def from_tooth_angles(cls, angles_deg: Sequence[float]) -> Wheel:
        """A wheel from its tooth angles (deg, any origin, within one revolution), on the coarsest
        grid of whole pitch positions that holds them within :data:`ANGLE_TOLERANCE_DEG`."""
        try:
            a = np.asarray(angles_deg, dtype=np.float64).ravel()
        except (TypeError, ValueError):
            raise WheelError(f"tooth angles must be a list of numbers (deg), got {angles_deg!r}") from None
        if a.size < 4 or not np.all(np.isfinite(a)):
            raise WheelError(f"tooth angles: need at least 4 finite angles (deg), got {a.size}")
        a = np.sort(np.mod(a - a.min(), 360.0))
        for n in range(2, MAX_POSITIONS + 1):
            pitch = 360.0 / n
            k = np.round(a / pitch)
            if np.all(np.abs(a - k * pitch) <= ANGLE_TOLERANCE_DEG):
                return cls.from_layout(n, [int(x) % n for x in k])
        raise WheelError(f"tooth angles {a.tolist()} lie on no grid of up to {MAX_POSITIONS} equal pitch "
                         f"positions (within {ANGLE_TOLERANCE_DEG} deg)")

    # ---- what a wheel is ----------------------------------------------------------------
    @property
    def n_teeth(self) -> int:
        """Teeth per revolution (58 on a 60-2 wheel)."""
        return len(self.present)

    @property
    def missing(self) -> int:
        """Pitch positions without a tooth (2 on a 60-2, 3 on a 36-2-1)."""
        return self.positions - self.n_teeth

    @property
    def pitch_deg(self) -> float:
        """Angle between two pitch positions, deg."""
        return 360.0 / self.positions

    @property
    def tooth_deg(self) -> np.ndarray:
        """Nominal angle of each tooth from tooth 0, deg."""
        return np.asarray(self.present, dtype=np.float64) * (360.0 / self.positions)

    @property
    def intervals(self) -> np.ndarray:
        """Interval into each tooth, pitches (``intervals[0]``: the reference gap)."""
        return _intervals(self.positions, self.present)

    @property
    def single_gap(self) -> bool:
        """Whether this is a ``teeth - missing`` wheel with one gap (60-2, 36-1)."""
        return self.present == tuple(range(self.n_teeth))

    @property
    def gaps(self) -> tuple[tuple[int, int], ...]:
        """``(tooth, missing)`` of every gap (an interval longer than the most common one): the
        tooth after it and the teeth it lacks, from tooth 0 on (none on a 12+1 wheel)."""
        iv = self.intervals
        nominal = _nominal(iv)
        return tuple((p, int(iv[p]) // nominal - 1) for p in range(iv.size) if iv[p] > nominal)

    def _canonical_name(self) -> str:
        if self.single_gap:
            return f"{self.positions}-{self.missing}"
        for name in list(NAMED_LAYOUTS) + [f"{self.positions}-" + "-".join(str(m) for _, m in self.gaps),
                                           f"{self.positions // 2}+1"]:
            try:
                if Wheel.from_pattern(name).present == self.present and Wheel.from_pattern(name).positions == \
                        self.positions:
                    return name
            except WheelError:
                pass
        return _map_string(self.positions, self.present)

    def describe(self) -> str:
        """One line: the name, teeth and positions, the gaps."""
        return f"{self.name} ({self.n_teeth} teeth on {self.positions} positions of {self.pitch_deg:g} deg)"

    @cached_property
    def sync_tables(self) -> SyncTables:
        """The per-tooth tables of the teeth kernel (:class:`SyncTables`)."""
        iv = self.intervals.astype(np.float64)
        n = iv.size
        ratio = iv / np.roll(iv, 1)
        event = ratio >= EVENT_RATIO
        if not event.any():
            raise WheelError(f"the wheel {self.name or _map_string(self.positions, self.present)} has no gap "
                             "(no interval at least 1.5 times the one before it) to find tooth 0 by")
        nominal = _nominal(self.intervals)
        irregular = self.intervals != nominal
        wide = irregular | np.roll(irregular, 1) | np.roll(irregular, -1)
        class_ratio = np.unique(ratio[event])
        ev_class = np.where(event, np.searchsorted(class_ratio, ratio), -1).astype(np.int64)
        ev_idx = np.flatnonzero(event)
        count = np.full(n, -1, np.int64)
        for j, p in enumerate(ev_idx):
            prev = ev_idx[j - 1]
            count[p] = (p - prev) % n or n
        same = [p for p in ev_idx if ev_class[p] == ev_class[0] and p != 0]
        need = bool(same)
        if need and any(count[p] == count[0] for p in same):
            raise WheelError(f"the wheel {self.name or _map_string(self.positions, self.present)}: tooth 0 "
                             "cannot be told from another tooth after a gap by its interval ratio and the "
                             "teeth since the previous gap")
        threshold = 0.5 * (float(ratio[~event].max()) + float(class_ratio[0]))
        beside = (iv[0] + iv[n - 1]) / iv[n - 2]
        return SyncTables(ratio=ratio, event=event.astype(np.uint8), wide=wide.astype(np.uint8),
                          event_class=ev_class, event_count=count, class_ratio=class_ratio,
                          need_count=need, threshold=threshold, beside_ratio=float(beside))


def _map_string(positions: int, present: Sequence[int]) -> str:
    s = set(present)
    return "".join("x" if i in s else "." for i in range(positions))


def parse_wheel(value: str | Sequence[float] | Wheel) -> Wheel:
    """A wheel from a pattern string, a list of tooth angles (deg), or a :class:`Wheel`."""
    if isinstance(value, Wheel):
        return value
    if isinstance(value, str):
        return Wheel.from_pattern(value)
    return Wheel.from_tooth_angles(value)
