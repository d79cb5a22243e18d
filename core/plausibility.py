"""Plausibility rules for what a user states: pressure units and ranges, crank speed, sample
rates, engine geometry, and an engine description against a recording's own engine.

Each rule is defined here once; the importers (:mod:`crankpress.acquire.import_map`,
``csv_import``, ``tdms_import``, ``angle_import``), the engine description's reader
(:mod:`crankpress.engine_description`) and the command line's ``--engine`` call it. A rule
returns the problem as a sentence (or raises :class:`PlausibilityError` with one); the
caller names the file, table and key. The limits are physical, wide enough for every engine
crankpress can process (four-stroke, 1 to 24 cylinders, from small single-cylinder engines
to large medium-speed marine and power-plant engines) and far from the values a mistaken
unit or gain gives (a factor of 10 or more, or the wrong sign).
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # numpy is imported where it is used: every --help reads this module
    import numpy as np

    from crankpress.engine_description import EngineDescription

__all__ = ["PlausibilityError", "PRESSURE_UNITS", "VOLT_UNITS", "pressure_unit_bar", "PRESSURE_LIMIT_BAR",
           "PressureSpan", "SPEED_RANGE_RPM", "speed_problem", "median_speed_rpm", "RATE_TOLERANCE",
           "EXACT_RATE_TOLERANCE", "rate_problem", "SPAN_OVERLAP_MIN", "span_problem", "named_unit_problem",
           "GEOMETRY_RANGES", "geometry_problem",
           "engine_contradictions"]


class PlausibilityError(ValueError):
    """A stated value is physically implausible or contradicts the data; the message says which and why."""


#: Pressure units of a channel's ``unit`` -> bar (1 psi = 6894.757 Pa).
PRESSURE_UNITS = {"bar": 1.0, "mbar": 1e-3, "kPa": 1e-2, "MPa": 10.0, "Pa": 1e-5, "psi": 0.0689475729}
#: Units a DAQ writes for a channel that still holds volts (a TDMS ``unit_string``): the mapping's
#: ``unit_per_volt`` then gives bar. Only accepted from channel properties, never as the mapping's ``unit``.
VOLT_UNITS = ("", "V", "Volts", "volts", "Volt")


def pressure_unit_bar(unit: str, where: str, *, from_properties: bool = False) -> float:
    """The factor from ``unit`` to bar (:data:`PRESSURE_UNITS`; an empty unit is bar).

    ``from_properties``: the unit is a DAQ channel property, where a volt unit
    (:data:`VOLT_UNITS`, the raw signal before the mapping's ``unit_per_volt``) also means
    bar after scaling. Raises :class:`PlausibilityError` naming ``where`` and the accepted units.
    """
    if unit in PRESSURE_UNITS:
        return PRESSURE_UNITS[unit]
    if unit == "" or (from_properties and unit in VOLT_UNITS):
        return 1.0
    if from_properties:  # a DAQ's spelling ("Bar", "PSI"); the range check catches an "Mbar" read as mbar
        folded = {k.lower(): v for k, v in PRESSURE_UNITS.items()}
        if unit.strip().lower() in folded:
            return folded[unit.strip().lower()]
        raise PlausibilityError(f"{where}: the channel property unit_string = {unit!r} is not a pressure unit; "
                                f"state the unit of the scaled samples in the mapping: unit = \"bar\" (or one of "
                                f"{', '.join(PRESSURE_UNITS)})")
    raise PlausibilityError(f"{where}: unit = {unit!r} is not a pressure unit; use one of {', '.join(PRESSURE_UNITS)} "
                            "(the samples after unit_per_volt / unit_offset are in this unit)")


def named_unit_problem(name: str, table: dict, where: str) -> str | None:
    """Why a pressure column or channel whose ``name`` ends in a pressure unit other than bar
    (``P1 [psi]``, ``Cylinder 1 (kPa)``) cannot be read with a mapping ``table`` that states no
    ``unit`` and no scaling (``unit_per_volt``, ``unit_offset``): its values would be taken as bar,
    the psi of a 23 bar peak as 340 bar, within every range check. None when the name states no
    such unit or the mapping says how to read the values."""
    if any(k in table for k in ("unit", "unit_per_volt", "unit_offset")):
        return None
    m = re.search(r"[\[(]\s*([A-Za-z]+)\s*[\])]\s*$", name)
    folded = {k.lower(): k for k in PRESSURE_UNITS}
    unit = folded.get(m.group(1).lower()) if m else None
    if unit is None or PRESSURE_UNITS[unit] == 1.0:
        return None
    return (f"{where}: {name!r} names {unit}, but the mapping gives no unit, so its values would be read as bar; "
            f"state unit = \"{unit}\" (or unit = \"bar\" if they are bar)")


#: Largest recorded pressure level and span of a pressure channel, bar. Peak pressures of
#: production and marine engines stay below 300 bar, cylinder-pressure sensors are rated up to
#: 250-300 bar with an overload margin; 500 bar is above any of them, and a gain ten times too
#: large exceeds it on any engine. The level bounds every sample (|p| <= 500 bar) but is no
#: tighter: a piezoelectric sensor's charge amplifier has an arbitrary zero (pegging finds the
#: absolute level; the simulator's relative traces sit 14 bar below zero), so an offset is
#: only refused where no sensor chain could have put it.
PRESSURE_LIMIT_BAR = 500.0
#: Smallest span, bar, over which the direction of a cylinder-pressure trace is judged (a
#: disconnected channel or a channel of noise has no direction).
SIGN_MIN_SPAN_BAR = 1.0


@dataclass
class PressureSpan:
    """The range and mean of one pressure channel's recorded samples in bar, gathered block by
    block; :meth:`problem` says why they are implausible.

    Rules: every sample within +-:data:`PRESSURE_LIMIT_BAR`, the span (max - min) at most
    that; and a cylinder's trace peaks upwards: over whole cycles its mean lies nearer its
    minimum than its maximum (the pressure is high only around firing TDC, some 60-100 of the
    720 deg of a cycle, fired or motored): ``max - mean`` is 3-20 times ``mean - min`` (a
    motored trace of 12 bar peak, 2.5 bar mean and 0.4 bar minimum: 4.5 times). A gain of the
    wrong sign turns that round; refused is a trace whose ``mean - min`` exceeds twice
    ``max - mean`` (a symmetric signal, neither way round, is let through).
    """

    lo_bar: float = math.inf
    hi_bar: float = -math.inf
    sum_bar: float = 0.0
    n: int = 0

    def add(self, values_bar: np.ndarray) -> None:
        """Gather one block of samples (bar)."""
        import numpy as np

        v = np.asarray(values_bar, dtype=np.float64)
        if v.size:
            self.lo_bar = min(self.lo_bar, float(v.min()))
            self.hi_bar = max(self.hi_bar, float(v.max()))
            self.sum_bar += float(v.sum())
            self.n += v.size

    def problem(self, *, cylinder: bool, final: bool = True) -> str | None:
        """Why the samples gathered so far are implausible, else None; the direction of a
        ``cylinder`` trace is judged when ``final`` (all samples gathered)."""
        if not self.n:
            return None
        lo, hi, lim = self.lo_bar, self.hi_bar, PRESSURE_LIMIT_BAR
        if not (math.isfinite(lo) and math.isfinite(hi) and math.isfinite(self.sum_bar)):
            return f"the scaled samples are not finite ({lo:g} .. {hi:g} bar)"
        if lo < -lim or hi > lim or hi - lo > lim:
            return (f"the scaled samples span {lo:.4g} .. {hi:.4g} bar, beyond the {lim:g} bar of any "
                    "cylinder-pressure sensor; check the gain and offset and the unit")
        mean = self.sum_bar / self.n
        if cylinder and final and hi - lo >= SIGN_MIN_SPAN_BAR and mean - lo > 2.0 * (hi - mean):
            return (f"the scaled samples ({lo:.4g} .. {hi:.4g} bar, mean {mean:.4g}) peak downwards: a cylinder's "
                    "pressure peaks upwards at firing TDC; check the sign of the gain")
        return None


#: Plausible mean crank speed of a recording, rpm. High: 20,000 rpm is above the fastest
#: four-stroke engines (Formula 1 engines were limited to 15,000-20,000 rpm, motorcycle engines
#: reach about 16,000). Low: the slowest running engines, large marine engines at dead slow,
#: turn at 20-30 rpm and a starter cranks at 100 rpm or more; below 10 rpm a revolution takes
#: more than 6 s. A time unit or a sample rate wrong by 10x or more leaves this range on any engine.
SPEED_RANGE_RPM = (10.0, 20_000.0)


def median_speed_rpm(edges_s: np.ndarray, edges_per_rev: int) -> float | None:
    """Crank speed, rpm, from the median time of one revolution of a train of ``edges_per_rev``
    edges a revolution (edge ``k`` to edge ``k + edges_per_rev``, so any wheel pattern; a
    standstill between runs does not move the median); None with less than a revolution."""
    import numpy as np

    e = np.asarray(edges_s, dtype=np.float64)
    n = int(edges_per_rev)
    if n < 1 or e.size <= n:
        return None
    rev_s = float(np.median(e[n:] - e[:-n]))
    return 60.0 / rev_s if rev_s > 0 else math.inf


def speed_problem(speed_rpm: float | None) -> str | None:
    """Why a crank speed (rpm) is implausible (:data:`SPEED_RANGE_RPM`), else None."""
    if speed_rpm is None:
        return None
    lo, hi = SPEED_RANGE_RPM
    if not lo <= speed_rpm <= hi:
        return (f"its edges give a crank speed of {speed_rpm:,.0f} rpm, outside {lo:g} .. {hi:,.0f} rpm of a running "
                "engine; check the time unit, the sample rate or timebase, and the wheel")
    return None


#: Largest relative difference between a stated sample rate and the file's own. Clocks of
#: DAQ cards agree to well below 0.1 %; 2 % leaves room for a time column printed coarsely
#: while a rate wrong by a factor (2x, 1000x) is far outside.
RATE_TOLERANCE = 0.02
#: The same for a rate the file stores as a number (a TDMS ``wf_increment``, an MDF time master,
#: read to 12 digits): nothing is printed coarsely, so a stated rate that differs is another
#: rate, and the stated one wins. Beside counters on their own timebase the pressure then drifts
#: against the crank by the difference times the file's length (50.85 kHz stated for a 50 kHz
#: ``wf_increment``, 1.7 %, as 48 kHz for the 48828.125 Hz of a DSA card: the angle of Pmax 76 deg
#: off on average over a 1.4 s file at 1400 rpm, net IMEP -4.7 bar for 3.3). 1e-6 passes a rate
#: typed to 6 digits and a float32 master (1e-7 over a second) and drifts 1 us in a second.
EXACT_RATE_TOLERANCE = 1e-6


def rate_problem(stated_hz: float, own_hz: float, stated: str, own: str,
                 tolerance: float = RATE_TOLERANCE) -> str | None:
    """Why a stated sample rate disagrees with the file's own (naming both) by more than
    ``tolerance`` (relative), else None."""
    if not (math.isfinite(own_hz) and own_hz > 0):
        return None
    if abs(stated_hz - own_hz) > tolerance * own_hz:
        pct = 100 * (stated_hz / own_hz - 1)
        return (f"{stated} = {stated_hz:.9g} Hz disagrees with {own} ({own_hz:.9g} Hz) by "
                f"{pct:+.1f} %; remove it or correct it" if abs(pct) >= 0.1 else
                f"{stated} = {stated_hz:.9g} Hz disagrees with {own} ({own_hz:.9g} Hz) by {pct:+.2g} %, more than "
                f"the {tolerance:g} of a rate the file stores; remove it or correct it")
    return None


#: Least share of the longer of two time spans that the other must overlap, for counter edges
#: and ADC samples of one import (one recording). Both usually run over the capture: their ends
#: differ by the arming of the cards (counters free-running from tens of ms before the trigger, a
#: train that stops before the last samples), a few per cent of a file's length, a few tens of
#: per cent on a capture of 0.2 s; but an edge list kept for a whole run beside a pressure capture
#: of a few seconds of it is a recording too (10 s of 60 s: 17 %). Samples on a time axis in the
#: wrong unit (an MDF time master marked s holding ms, a CSV ``time_unit`` of ms for a column in s)
#: span 1000 times the edges (or 1/1000), an overlap of 0.1 %, and one of minutes read as s 1/60:
#: 5 % lies between.
SPAN_OVERLAP_MIN = 0.05

#: Time units a span ratio is recognised as, for the hint (factor of the analogue span over the edges').
_SPAN_FACTORS = ((1e3, "ms"), (1e6, "us"), (1e9, "ns"), (60.0, "min"))


def span_problem(edges_s: tuple[float, float], samples_s: tuple[float, float], edges: str, samples: str,
                 clock: str) -> str | None:
    """Why counter edges spanning ``edges_s`` (s since the trigger, from their timebase) and ADC
    samples spanning ``samples_s`` (from their sample rate or time axis) cannot be one recording:
    their overlap is less than :data:`SPAN_OVERLAP_MIN` of the longer span; else None.

    ``edges`` and ``samples`` name them, ``clock`` is where the samples' time comes from (the
    unit of a time master, ``time_unit``, a rate), named in the advice."""
    (e0, e1), (s0, s1) = (float(edges_s[0]), float(edges_s[1])), (float(samples_s[0]), float(samples_s[1]))
    de, ds = e1 - e0, s1 - s0
    if not (de > 0 and ds > 0 and math.isfinite(de) and math.isfinite(ds)):
        return None
    overlap = max(0.0, min(e1, s1) - max(e0, s0))
    if overlap >= SPAN_OVERLAP_MIN * max(de, ds):
        return None
    ratio = ds / de
    guess = ""
    for f, unit in _SPAN_FACTORS:
        if abs(ratio / f - 1) < 0.1:
            guess = f", as if the samples' times were in {unit} and read as s"
        elif abs(ratio * f - 1) < 0.1:
            guess = f", as if the samples' times were in s and read as {unit}"
        if guess:
            break
    return (f"{samples} span {s0:.6g} .. {s1:.6g} s, {edges} {e0:.6g} .. {e1:.6g} s: "
            f"{ratio:.4g} times as long{guess}; the samples and edges of one recording overlap for most of their "
            f"span, these for {overlap:.3g} s (less than {SPAN_OVERLAP_MIN:.0%} of the longer): check {clock}")


#: Plausible engine geometry: quantity -> (low, high). Bore and stroke, mm: from small
#: single-cylinder four-strokes (garden tools and model engines, bores of 20-40 mm; 10 mm leaves
#: margin) to the largest engines built (medium-speed four-strokes of 640 mm bore and 900 mm
#: stroke, crosshead two-strokes of 960 mm bore and 3.5 m stroke). A length in m or cm entered
#: as mm (0.079, 7.9) falls below, one in um above. Con-rod length over crank radius
#: (``conrod / (stroke / 2)``): 2.5-5 in built engines; below 2 the rod would hit the cylinder,
#: above 10 no engine is built. Compression ratio: 4 (the variable-ratio CFR test engine's
#: lowest) to 40 (research engines; diesels reach 23-25).
GEOMETRY_RANGES = {"bore_mm": (10.0, 1000.0), "stroke_mm": (10.0, 3500.0), "conrod_over_crank_radius": (2.0, 10.0),
                   "compression_ratio": (4.0, 40.0)}


def geometry_problem(bore_mm: float, stroke_mm: float, conrod_mm: float,
                     compression_ratio: float) -> tuple[str, str] | None:
    """``(quantity, why)`` of the first implausible value (:data:`GEOMETRY_RANGES`; quantity is
    ``bore``, ``stroke``, ``conrod`` or ``compression_ratio``), else None."""
    (b0, b1), (s0, s1) = GEOMETRY_RANGES["bore_mm"], GEOMETRY_RANGES["stroke_mm"]
    (r0, r1), (c0, c1) = GEOMETRY_RANGES["conrod_over_crank_radius"], GEOMETRY_RANGES["compression_ratio"]
    if not b0 <= bore_mm <= b1:
        return "bore", f"a bore of {bore_mm:g} mm is outside {b0:g} .. {b1:g} mm (is it in another unit?)"
    if not s0 <= stroke_mm <= s1:
        return "stroke", f"a stroke of {stroke_mm:g} mm is outside {s0:g} .. {s1:g} mm (is it in another unit?)"
    ratio = conrod_mm / (stroke_mm / 2.0)
    if not r0 <= ratio <= r1:
        return "conrod", (f"a con-rod of {conrod_mm:g} mm is {ratio:.3g} crank radii "
                          f"(stroke / 2 = {stroke_mm / 2:g} mm), outside {r0:g} .. {r1:g} "
                          "(the length between the pin centres)")
    if not c0 <= compression_ratio <= c1:
        return "compression_ratio", (f"a compression ratio of {compression_ratio:g} is outside {c0:g} .. {c1:g} "
                                     "(the geometric ratio (V_s + V_c) / V_c)")
    return None


def _order_text(firing_tdc_deg: Sequence[float]) -> str:
    """Firing order of evenly firing TDCs (``1-3-4-2``), else the TDC angles."""
    order = [c + 1 for c, _ in sorted(enumerate(firing_tdc_deg), key=lambda it: it[1])]
    return "firing order " + "-".join(map(str, order)) + " (firing TDCs " + \
        ", ".join(f"{t:g}" for t in firing_tdc_deg) + " deg)"


def engine_contradictions(stated: EngineDescription, recorded: EngineDescription | None,
                          recorded_ppr: int | None = None, *, recorded_wheel: tuple[int, int, str] | None = None,
                          encoder_stated: bool = True) -> list[str]:
    """Where a description ``stated`` contradicts a recording's own engine, one sentence each
    naming both values: the cylinder count and the firing order (``recorded``, None when the
    recording does not describe its engine), the encoder's marks a revolution
    (``recorded_ppr``, the recording's ``sensors.encoder.ppr``) and a tooth wheel's positions
    and missing teeth (``recorded_wheel``: ``(positions, missing, name)`` of the recorded
    teeth); the last two compared when ``encoder_stated`` (the description has an
    ``[encoder]`` table) and of the same kind (a ppr on a tooth-wheel recording is not
    compared: it describes no sensor of it)."""
    import numpy as np

    out = []
    if recorded is not None and not recorded.is_default:
        gs, gr = stated.geometry, recorded.geometry
        if gs.n_cylinders != gr.n_cylinders:
            out.append(f"cylinders = {gs.n_cylinders}, the recording's engine has {gr.n_cylinders}")
        elif not np.allclose(gs.firing_tdc_deg, gr.firing_tdc_deg, rtol=0.0, atol=1e-6):
            out.append(f"{_order_text(gs.firing_tdc_deg)}, the recording's engine has "
                       f"{_order_text(gr.firing_tdc_deg)}")
    ppr = stated.encoder.get("ppr")
    if encoder_stated and recorded_ppr is not None and ppr is not None and int(ppr) != int(recorded_ppr):
        out.append(f"[encoder] ppr = {ppr}, the recording's encoder has {recorded_ppr} marks a revolution")
    teeth, missing = stated.encoder.get("teeth"), stated.encoder.get("missing", 0)
    if encoder_stated and recorded_wheel is not None and teeth is not None and (
            int(teeth), int(missing)) != tuple(recorded_wheel[:2]):
        out.append(f"[encoder] teeth = {teeth}, missing = {missing}, the recording's wheel is {recorded_wheel[2]} "
                   f"({recorded_wheel[0]} positions, {recorded_wheel[1]} missing)")
    return out
