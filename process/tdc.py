"""The index-to-TDC angle (``tdc_offset_deg``) from motored cycles (``crankpress tdc``).

The recording is processed on a fine crank-angle grid with the expected offset (an engine
file's; else 0, the index frame: the 1 ppr index edge taken as the firing TDC of cylinder 1). Each
cylinder's trace around each of its firing TDCs, as an expected offset (an engine
file's) places them, is then analysed on its own (a *cylinder-cycle*):

1. **Single-zone fit.** ``ln p`` over local -60..+60 deg is fitted by least squares with
   ``ln p = a - int gamma(T) dlnV(x - d) - k_h H(x) - k_b M(x)`` where ``x`` is the angle
   from the nominal TDC, ``d`` the TDC position sought, ``gamma = g0 - g1 (T - 300 K)``,
   ``H`` the integrated wall heat loss of Hohenberg's correlation (shape
   ``(gamma - 1) p^0.8 T^-0.4 A_w (T - T_wall) / (p V)``) and ``M`` the integrated ring
   leak (shape ``sqrt(T) / V``); ``T`` follows from ``p V`` (ideal gas, the charge at
   ``T_REF_K`` at intake BDC). For fixed ``d`` the model is linear in
   ``(a, g0, g1, k_h, k_b)``; ``d`` minimises the weighted residual (weights ``p``).
2. **Thermodynamic loss angle.** The loss angle is the fitted model's peak angle minus
   its TDC (negative: losses put the peak before TDC). TDC = the *measured* angle of peak
   pressure minus that loss angle. Both peak angles use the same estimator (the vertex of a
   parabola over +-6 deg around the raw symmetry axis), so its own bias cancels.
3. **Pressure-curve symmetry.** The mean midpoint of the angle pairs at equal pressure,
   over levels 50..90 % of Pmax. Raw, it lies before TDC by about the loss angle (losses
   make the curve lopsided), and is reported as such; corrected, the same estimator's
   bias on the fitted model curve is taken off.

The offset of a cylinder-cycle whose TDC lies ``x`` deg after its nominal TDC in a frame
processed with offset ``o`` is ``o - x``: the index lies that many deg after the firing
TDC (the convention of ``tdc_offset_deg``, docs/processing-pressure.md).
Cylinder-cycles are rejected (with the reason) when the trace is incomplete, when they
show a heat release (a fired cycle) or a peak far from TDC, or when the fit fails.
"""

from __future__ import annotations

import collections
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numba
import numpy as np

from ..conventions import CYCLE_DEG
from ..engine import EngineGeometry
from ..wording import plural
from .metrics import nanmean

if TYPE_CHECKING:
    from ..engine_description import EngineDescription
    from ..recording.blocks import CylinderPressure
    from .calibration import EncoderCalibration
    from .tooth_calibration import ToothCalibration

__all__ = ["TdcError", "MethodStats", "TdcResult", "analyse_cylinder_cycle", "tdc_from_pressure",
           "analyse_fired_cycle", "fired_tdc_from_pressure", "find_fired_tdc_offset", "FiredTdcResult",
           "find_tdc_offset", "rejection_groups", "clock_drift_warning", "fired_check", "channel_order_warning",
           "channel_order_problem", "pressure_asymmetry", "MOTORED_MAX_ASYMMETRY", "WINDOW_DEG", "T_REF_K", "T_WALL_K"]

#: Half width of the analysed window around each TDC, deg.
WINDOW_DEG = 60.0
#: Assumed charge temperature at intake BDC (sets the temperature scale of the fit), K.
T_REF_K = 330.0
#: Assumed wall temperature of the heat-loss shape, K.
T_WALL_K = 400.0
#: Equal-pressure levels of the symmetry method, fractions of Pmax.
SYMMETRY_LEVELS = np.linspace(0.5, 0.9, 17)
#: Half width of the parabola through the peak, deg (wide: the vertex of a flat peak in noise).
PEAK_HALF_WIDTH_DEG = 6.0
#: Apparent heat release over -40..+80 deg, as a fraction of the compression work, above
#: which a cylinder-cycle counts as fired.
FIRED_HEAT_FRACTION = 0.15


class TdcError(ValueError):
    """The recording cannot give the TDC offset (no usable motored cycles, methods disagree)."""


@dataclass(frozen=True)
class MethodStats:
    """One method's offsets, deg: per cylinder (1-based keys) and over all cylinder-cycles."""

    name: str
    per_cylinder: dict  # cylinder -> ndarray of offsets, deg

    @property
    def values_deg(self) -> np.ndarray:
        parts = [v for v in self.per_cylinder.values() if len(v)]
        return np.concatenate(parts) if parts else np.empty(0)

    @property
    def mean_deg(self) -> float:
        """Mean of the per-cylinder means (every indicated cylinder weighs the same)."""
        means = [float(np.mean(v)) for v in self.per_cylinder.values() if len(v)]
        return float(np.mean(means)) if means else math.nan

    @property
    def std_deg(self) -> float:
        v = self.values_deg
        return float(np.std(v, ddof=1)) if v.size > 1 else math.nan

    @property
    def n(self) -> int:
        return int(self.values_deg.size)


@dataclass
class TdcResult:
    """Everything ``crankpress tdc`` reports."""

    processing_offset_deg: float  # the frame processed in (0 = the index frame)
    thermodynamic: MethodStats
    symmetry_raw: MethodStats
    symmetry: MethodStats
    loss_angle: MethodStats  # the fitted loss angle per cylinder-cycle, deg (negative: peak before TDC)
    rejected: list = field(default_factory=list)  # (cycle, cylinder, reason)
    warnings: list = field(default_factory=list)
    mode: str | None = None
    speed_rpm: float | None = None
    expected_offset_deg: float = 0.0  # where the analysis windows were centred

    @property
    def offset_deg(self) -> float:
        """The answer: the thermodynamic loss-angle method's mean offset."""
        return self.thermodynamic.mean_deg

    @property
    def disagreement_deg(self) -> float:
        return abs(self.thermodynamic.mean_deg - self.symmetry.mean_deg)


# ---- one cylinder-cycle -------------------------------------------------------------------
def _peak_angle(x_deg: np.ndarray, p: np.ndarray, centre_deg: float) -> float:
    """Angle of the maximum: vertex of the least-squares parabola over ``centre +- PEAK_HALF_WIDTH_DEG``."""
    sel = np.abs(x_deg - centre_deg) <= PEAK_HALF_WIDTH_DEG + 1e-9
    c2, c1, _ = np.polyfit(x_deg[sel] - centre_deg, p[sel], 2)
    return float(centre_deg - 0.5 * c1 / c2) if c2 < 0 else math.nan


def _symmetry_axis(x_deg: np.ndarray, p: np.ndarray) -> float:
    """Mean midpoint of the equal-pressure angle pairs over SYMMETRY_LEVELS of the peak, deg."""
    i = int(np.argmax(p))
    pmax = p[i]
    rise_x, rise_p = x_deg[:i + 1], p[:i + 1]
    fall_x, fall_p = x_deg[i:][::-1], p[i:][::-1]
    mids = []
    for q in SYMMETRY_LEVELS * pmax:
        # last crossing before the peak, first after it (monotone near the peak)
        ja = np.nonzero(rise_p < q)[0]
        jb = np.nonzero(fall_p < q)[0]
        if not ja.size or not jb.size:
            return math.nan
        a = ja[-1]
        b = jb[-1]
        xa = rise_x[a] + (q - rise_p[a]) / (rise_p[a + 1] - rise_p[a]) * (rise_x[a + 1] - rise_x[a])
        xb = fall_x[b] + (q - fall_p[b]) / (fall_p[b + 1] - fall_p[b]) * (fall_x[b + 1] - fall_x[b])
        mids.append(0.5 * (xa + xb))
    return float(np.mean(mids))


def _cumtrapz(y: np.ndarray, dx: float) -> np.ndarray:
    out = np.zeros_like(y)
    np.cumsum(0.5 * (y[1:] + y[:-1]) * dx, out=out[1:])
    return out


class _Fit:
    """Least-squares single-zone motored model of one trace, for a trial TDC position."""

    def __init__(self, geom: EngineGeometry, x_deg: np.ndarray, p_bar: np.ndarray, p_ref_bar: float,
                 v_ref_m3: float) -> None:
        self.geom, self.x, self.p = geom, x_deg, p_bar
        self.lnp = np.log(p_bar)
        self.w = p_bar / p_bar.max()
        self.pv_ref = p_ref_bar * v_ref_m3
        self.dx = math.radians(float(x_deg[1] - x_deg[0]))

    def basis(self, d_deg: float) -> np.ndarray:
        g = self.geom
        v = g.cylinder_volume_m3(self.x - d_deg)
        t = T_REF_K * self.p * v / self.pv_ref
        lnv = np.log(v)
        dlnv = np.gradient(lnv, self.dx)
        a_wall = 2.0 * g.piston_area_m2 + 4.0 * v / g.bore_m
        heat = self.p ** 0.8 * t ** -0.4 * a_wall * (t - T_WALL_K) / (self.p * v) * 1e-3
        leak = np.sqrt(t) / v * 1e-6
        cols = [np.ones_like(lnv), -(lnv - lnv[0]), _cumtrapz((t - 300.0) * dlnv, self.dx) * 1e-3,
                -_cumtrapz(heat, self.dx), -_cumtrapz(leak, self.dx)]
        return np.stack(cols, axis=1)

    def solve(self, d_deg: float) -> tuple[np.ndarray, np.ndarray, float]:
        a = self.basis(d_deg)
        coef, *_ = np.linalg.lstsq(a * self.w[:, None], self.lnp * self.w, rcond=None)
        model = a @ coef
        return coef, model, float(np.sum((self.w * (self.lnp - model)) ** 2))

    def best(self, guess_deg: float) -> float | None:
        """TDC position minimising the residual, searched from 1.5 deg before to 3 deg after ``guess_deg``."""
        grid = guess_deg + np.arange(-1.5, 3.0 + 1e-9, 0.5)  # losses put the axis before TDC
        rss = [self.solve(d)[2] for d in grid]
        j = int(np.argmin(rss))
        if j in (0, grid.size - 1):
            return None
        _, d = bounded_minimum(lambda d: self.solve(d)[2], grid[j - 1], grid[j + 1], xatol=1e-3)
        return float(d)


def _heat_fraction(geom: EngineGeometry, x_deg: np.ndarray, p_bar: np.ndarray, gamma: float = 1.33) -> float:
    """Apparent heat release over -40..+80 deg over the compression work -120..0 (fired > 0.15)."""
    v = geom.cylinder_volume_m3(x_deg)
    dv, dp = np.diff(v), np.diff(p_bar)
    pm, vm = 0.5 * (p_bar[1:] + p_bar[:-1]), 0.5 * (v[1:] + v[:-1])
    dq = gamma / (gamma - 1.0) * pm * dv + vm * dp / (gamma - 1.0)
    xm = 0.5 * (x_deg[1:] + x_deg[:-1])
    comp = -np.sum((pm * dv)[(xm >= -120.0) & (xm <= 0.0)])
    return float(np.sum(dq[(xm >= -40.0) & (xm <= 80.0)]) / comp)


def analyse_cylinder_cycle(geom: EngineGeometry, x_deg: np.ndarray, p_bar: np.ndarray,
                           p_ref_bar: float) -> dict[str, float] | str:
    """TDC position of one motored trace by both methods, or the reason it cannot be used.

    Parameters
    ----------
    geom : EngineGeometry
    x_deg : ndarray
        Uniform angles from the cylinder's nominal firing TDC in the processing frame, deg,
        covering at least -120..+80 deg.
    p_bar : ndarray
        Absolute (pegged) pressure at ``x_deg``, bar.
    p_ref_bar : float
        Pressure at the intake BDC before (local -180 deg), bar: with ``T_REF_K`` the
        temperature scale.

    Returns
    -------
    dict or str
        ``{"thermodynamic", "symmetry_raw", "symmetry", "loss_angle", "fit_tdc"}`` (deg,
        positions of TDC after the nominal TDC, and the loss angle), or a reason string.
    """
    if not np.all(np.isfinite(p_bar)):
        return "incomplete trace (an excluded revolution or the end of the record)"
    qf = _heat_fraction(geom, x_deg, p_bar)
    if qf > FIRED_HEAT_FRACTION:
        return f"fired cycle (heat release {100 * qf:.0f} % of the compression work; motored gives < 0)"
    win = np.abs(x_deg) <= WINDOW_DEG + 1e-9
    x, p = x_deg[win], p_bar[win]
    if np.min(p) <= 0.0:
        return "pegging failed (pressure <= 0 bar near TDC)"
    if not p_ref_bar > 0.0:  # the fit's temperature scale: T_REF_K at this pressure
        return f"pegging failed (pressure {p_ref_bar:.3g} bar at the intake BDC before, not above 0)"
    i_pk = int(np.argmax(p))
    if abs(x[i_pk]) > 10.0:
        return f"not a motored compression (peak pressure {x[i_pk]:+.1f} deg from the nominal TDC)"
    sym_raw = _symmetry_axis(x, p)
    if not math.isfinite(sym_raw):
        return "no symmetric peak (no equal-pressure pairs at 50..90 % of Pmax within +-60 deg)"
    x_pk = _peak_angle(x, p, sym_raw)
    if not math.isfinite(x_pk):
        return "no symmetric peak (the pressure is not concave around its maximum)"
    fit = _Fit(geom, x, p, p_ref_bar, float(geom.cylinder_volume_m3(-180.0)))
    d = fit.best(sym_raw)
    if d is None:
        return f"single-zone fit failed (no TDC within -1.5..+3 deg of the symmetry axis {sym_raw:+.2f} deg)"
    coef, model, _ = fit.solve(d)
    if not (1.2 < coef[1] < 1.5):
        return f"single-zone fit failed (gamma {coef[1]:.3f} at 300 K, expected 1.2..1.5: not motored air)"
    p_model = np.exp(model)
    rel_rms = float(np.sqrt(np.mean((p - p_model) ** 2)) / p.max())
    if rel_rms > 0.01:
        return f"single-zone fit failed (residual {100 * rel_rms:.1f} % of Pmax RMS, more than 1 %)"
    loss = _peak_angle(x, p_model, sym_raw) - d
    sym_bias = _symmetry_axis(x, p_model) - d
    return {"thermodynamic": x_pk - loss, "symmetry_raw": sym_raw, "symmetry": sym_raw - sym_bias,
            "loss_angle": loss, "fit_tdc": d}


# ---- motored or fired: the trace's symmetry about its peak (no TDC, no metadata) --------------
#: Half width of the symmetry test, deg either side of the axis.
SYMMETRY_TEST_HALF_DEG = 90.0
#: Axes tried, deg either side of the highest sample.
SYMMETRY_TEST_SEARCH_DEG = 15.0
#: A cylinder-cycle whose trace departs from its best mirror image by less than this fraction of
#: its rise is motored. Chosen on simulated recordings (motored 0.5..0.8 %, fired 3.8..8 %, at
#: 1200..3000 rpm, 3..30 N m, two engines); checked on other speeds, loads and engines in
#: tests/process/test_tdc_fired.py.
MOTORED_MAX_ASYMMETRY = 0.02


def pressure_asymmetry(x_deg: np.ndarray, p_bar: np.ndarray) -> tuple[float, float]:
    """How far a trace is from symmetric about its best axis, and that axis.

    For each axis ``c`` on the sample grid (and half-way between samples) within
    ``SYMMETRY_TEST_SEARCH_DEG`` of the highest sample, the RMS of ``p(c + u) - p(c - u)`` over
    ``0 < u <= SYMMETRY_TEST_HALF_DEG``; the smallest, over the rise (the highest sample minus the
    lowest within the test span). A motored compression is nearly its own mirror image (heat loss
    and blow-by put well under 1 % of asymmetry into it); combustion raises the expansion far
    above the compression at equal distance from the peak (several %). Needs no TDC, so a wrong
    TDC cannot make a motored cycle look fired.

    Parameters
    ----------
    x_deg : ndarray
        Uniform angles, deg, covering the peak +- (``SYMMETRY_TEST_HALF_DEG`` +
        ``SYMMETRY_TEST_SEARCH_DEG``).
    p_bar : ndarray
        Pressure at ``x_deg``, bar (finite).

    Returns
    -------
    (float, float)
        Asymmetry (fraction of the rise; NaN when the trace does not cover the test), and the
        axis, deg in the frame of ``x_deg``.
    """
    step = float(x_deg[1] - x_deg[0])
    i_pk = int(np.argmax(p_bar))
    m = int(round(SYMMETRY_TEST_HALF_DEG / step))
    s = int(round(SYMMETRY_TEST_SEARCH_DEG / step))
    if i_pk - s - m - 1 < 0 or i_pk + s + m + 1 >= p_bar.size:
        return math.nan, math.nan
    u = np.arange(1, m + 1)
    # every axis at once, in the order (sample j, then half-way to j + 1): row 2 (j - i_pk + s) + half
    j = np.repeat(np.arange(i_pk - s, i_pk + s + 1), 2)
    half = np.tile(np.array([0, 1]), 2 * s + 1)
    r = p_bar[j[:, None] + u] - p_bar[(j + half)[:, None] - u]  # the pairs j + half/2 +- (u - half/2)
    v = np.add.reduce(r * r, axis=1) / m  # each row's np.mean, bit for bit
    k = int(np.argmin(v))  # the first smallest, as a strict "<" over the axes in order
    best, axis = float(v[k]), float(x_deg[j[k]]) + 0.5 * step * int(half[k])
    span = p_bar[i_pk - s - m:i_pk + s + m + 1]
    rise = float(p_bar[i_pk] - span.min())
    return (math.sqrt(best) / rise if rise > 0 else math.nan), axis


# ---- fired cycles: the polytropic compression before combustion ------------------------------
#: Compression fit window: from this many deg before TDC ...
FIRED_WINDOW_START_DEG = 100.0
#: ... to this many deg before the start of combustion (the angle where the apparent heat
#: release reaches ``SOC_FRACTION`` of its rise), and never after TDC + this:
SOC_MARGIN_DEG = 3.0
FIRED_WINDOW_MAX_END_DEG = 30.0
SOC_FRACTION = 0.005
#: A fit window shorter than this (combustion starts too early) rejects the cycle, deg.
FIRED_MIN_WINDOW_DEG = 40.0
#: The first, coarsest search of :func:`analyse_fired_cycle` fits the trace at this spacing (every
#: sample of a finer grid but one in ``round(1 / step)``), deg: two thirds of the trials are made
#: there, and they only place the finer searches.
COARSE_FIT_SPACING_DEG = 1.0
#: Bounds of the polytropic exponent of the fit.
POLYTROPIC_N_BOUNDS = (1.05, 1.6)


def _polytropic_fit(v_m3: np.ndarray, p_bar: np.ndarray) -> tuple[float, float]:
    """(residual sum of squares, n) of ``p = C V^-n + dp`` by least squares, ``C``, ``dp``
    linear for each ``n`` (a pegging error is the ``dp``; Tunestål's sensor offset), ``n`` searched
    over :data:`POLYTROPIC_N_BOUNDS` (:func:`_polytropic_minima`)."""
    lv = np.log(v_m3 / v_m3.max())
    fun, n = _polytropic_minima(lv[None, :], p_bar - p_bar.mean(), *POLYTROPIC_N_BOUNDS, 1e-4, 500)
    return float(fun[0]), float(n[0])


def _polytropic_rss_grid(v_m3: np.ndarray, p_bar: np.ndarray) -> list[float]:
    """The residual sum of squares of :func:`_polytropic_fit` of every row of ``v_m3`` (the volumes of
    one trial TDC a row) against the one trace ``p_bar``, all rows in one kernel call: each row's value
    is the one ``_polytropic_fit`` gives it alone, bit for bit (the same kernel on that row)."""
    lv = np.log(v_m3 / v_m3.max(axis=1, keepdims=True))
    fun, _ = _polytropic_minima(lv, p_bar - p_bar.mean(), *POLYTROPIC_N_BOUNDS, 1e-4, 500)
    return fun.tolist()


@numba.njit(cache=True, nogil=True)
def _polytropic_rss(lv: np.ndarray, pc: np.ndarray, n: float, x: np.ndarray) -> float:  # pragma: no cover
    """The residual sum of squares of ``pc ~ c (e^(-n lv) - mean)`` (the centred two-parameter least
    squares of :func:`_polytropic_fit` at one ``n``); ``x`` scratch of ``lv``'s size."""
    m = lv.size
    s = 0.0
    for i in range(m):
        x[i] = math.exp(-n * lv[i])
        s += x[i]
    mean = s / m
    sxx = 0.0
    sxp = 0.0
    for i in range(m):
        x[i] -= mean
        sxx += x[i] * x[i]
        sxp += x[i] * pc[i]
    coef = sxp / sxx if sxx > 0.0 else 0.0
    rss = 0.0
    for i in range(m):
        r = pc[i] - coef * x[i]
        rss += r * r
    return rss


@numba.njit(cache=True, nogil=True)
def _polytropic_minima(lv: np.ndarray, pc: np.ndarray, lo: float, hi: float, xatol: float,
                       max_calls: int) -> tuple[np.ndarray, np.ndarray]:  # pragma: no cover
    """``(rss, n)`` per row of ``lv`` (rows, m: the log volume ratios of one trial TDC a row) at the
    minimum over ``n`` in ``lo .. hi`` of :func:`_polytropic_rss` against the centred pressure ``pc``
    (m,): :func:`bounded_minimum`'s search (Brent's bounded method, scipy's ``fminbound``) step for
    step on each row. The TDC check of every ``process`` runs thousands of these searches."""
    rows = lv.shape[0]
    fun = np.empty(rows)
    arg = np.empty(rows)
    x = np.empty(lv.shape[1])
    sqrt_eps = math.sqrt(2.2e-16)
    golden_mean = 0.5 * (3.0 - math.sqrt(5.0))
    for row in range(rows):
        v = lv[row]
        a, b = lo, hi
        fulc = a + golden_mean * (b - a)
        nfc, xf = fulc, fulc
        rat = 0.0
        e = 0.0
        fx = _polytropic_rss(v, pc, xf, x)
        num = 1
        ffulc = fx
        fnfc = fx
        xm = 0.5 * (a + b)
        tol1 = sqrt_eps * abs(xf) + xatol / 3.0
        tol2 = 2.0 * tol1
        while abs(xf - xm) > (tol2 - 0.5 * (b - a)):
            golden = True
            if abs(e) > tol1:  # a parabolic step, when acceptable
                golden = False
                r = (xf - nfc) * (fx - ffulc)
                q = (xf - fulc) * (fx - fnfc)
                p = (xf - fulc) * q - (xf - nfc) * r
                q = 2.0 * (q - r)
                if q > 0.0:
                    p = -p
                q = abs(q)
                r = e
                e = rat
                if abs(p) < abs(0.5 * q * r) and p > q * (a - xf) and p < q * (b - xf):
                    rat = (p + 0.0) / q
                    u = xf + rat
                    if (u - a) < tol2 or (b - u) < tol2:
                        rat = tol1 * (-1.0 if xm - xf < 0 else 1.0)
                else:
                    golden = True
            if golden:
                e = (a - xf) if xf >= xm else (b - xf)
                rat = golden_mean * e
            u = xf + (-1.0 if rat < 0 else 1.0) * max(abs(rat), tol1)
            fu = _polytropic_rss(v, pc, u, x)
            num += 1
            if fu <= fx:
                if u >= xf:
                    a = xf
                else:
                    b = xf
                fulc, ffulc = nfc, fnfc
                nfc, fnfc = xf, fx
                xf, fx = u, fu
            else:
                if u < xf:
                    a = u
                else:
                    b = u
                if fu <= fnfc or nfc == xf:
                    fulc, ffulc = nfc, fnfc
                    nfc, fnfc = u, fu
                elif fu <= ffulc or fulc == xf or fulc == nfc:
                    fulc, ffulc = u, fu
            xm = 0.5 * (a + b)
            tol1 = sqrt_eps * abs(xf) + xatol / 3.0
            tol2 = 2.0 * tol1
            if num >= max_calls:
                break
        fun[row] = fx
        arg[row] = xf
    return fun, arg


def bounded_minimum(func: Callable[[float], float], lo: float, hi: float, *, xatol: float = 1e-5,
                    max_calls: int = 500) -> tuple[float, float]:
    """``(func(x), x)`` at the minimum of ``func`` on ``lo .. hi`` by Brent's bounded method: the
    algorithm of ``scipy.optimize.minimize_scalar(method="bounded")`` (scipy's ``fminbound``, BSD
    licence) step for step, so its result is scipy's to the bit, without scipy's per-call overhead
    (which is most of the time of a small ``func``: the TDC check of every ``process`` does thousands)."""
    sqrt_eps = math.sqrt(2.2e-16)
    golden_mean = 0.5 * (3.0 - math.sqrt(5.0))
    a, b = lo, hi
    fulc = a + golden_mean * (b - a)
    nfc, xf = fulc, fulc
    rat = e = 0.0
    fx = func(xf)
    num = 1
    ffulc = fnfc = fx
    xm = 0.5 * (a + b)
    tol1 = sqrt_eps * abs(xf) + xatol / 3.0
    tol2 = 2.0 * tol1
    while abs(xf - xm) > (tol2 - 0.5 * (b - a)):
        golden = True
        if abs(e) > tol1:  # a parabolic step, when acceptable
            golden = False
            r = (xf - nfc) * (fx - ffulc)
            q = (xf - fulc) * (fx - fnfc)
            p = (xf - fulc) * q - (xf - nfc) * r
            q = 2.0 * (q - r)
            if q > 0.0:
                p = -p
            q = abs(q)
            r = e
            e = rat
            if abs(p) < abs(0.5 * q * r) and p > q * (a - xf) and p < q * (b - xf):
                rat = (p + 0.0) / q
                x = xf + rat
                if (x - a) < tol2 or (b - x) < tol2:
                    rat = tol1 * (-1.0 if xm - xf < 0 else 1.0)
            else:
                golden = True
        if golden:
            e = (a - xf) if xf >= xm else (b - xf)
            rat = golden_mean * e
        x = xf + (-1.0 if rat < 0 else 1.0) * max(abs(rat), tol1)
        fu = func(x)
        num += 1
        if fu <= fx:
            if x >= xf:
                a = xf
            else:
                b = xf
            fulc, ffulc = nfc, fnfc
            nfc, fnfc = xf, fx
            xf, fx = x, fu
        else:
            if x < xf:
                a = x
            else:
                b = x
            if fu <= fnfc or nfc == xf:
                fulc, ffulc = nfc, fnfc
                nfc, fnfc = x, fu
            elif fu <= ffulc or fulc == xf or fulc == nfc:
                fulc, ffulc = x, fu
        xm = 0.5 * (a + b)
        tol1 = sqrt_eps * abs(xf) + xatol / 3.0
        tol2 = 2.0 * tol1
        if num >= max_calls:
            break
    return fx, xf


#: The compression the trace is pegged on before its start of combustion is found (:func:`_polytropic_dp`),
#: deg from TDC: the processing's pegging window.
PEG_WINDOW_DEG = (-100.0, -30.0)


def _polytropic_dp(geom: EngineGeometry, x_deg: np.ndarray, p_bar: np.ndarray, d_deg: float, n: float) -> float:
    """The offset ``dp`` of ``p = C V(x - d)^-n + dp`` fitted over :data:`PEG_WINDOW_DEG` about the trial
    TDC ``d`` (bar; 0 with fewer than 10 points or a gap there)."""
    fit = np.flatnonzero((x_deg >= d_deg + PEG_WINDOW_DEG[0]) & (x_deg <= d_deg + PEG_WINDOW_DEG[1]))
    if fit.size < 10 or not np.all(np.isfinite(p_bar[fit])):
        return 0.0
    a = np.stack([geom.cylinder_volume_m3(x_deg[fit] - d_deg) ** -n, np.ones(fit.size)], axis=1)
    return float(np.linalg.lstsq(a, p_bar[fit], rcond=None)[0][1])


def _soc_deg(geom: EngineGeometry, x_deg: np.ndarray, p_bar: np.ndarray, d_deg: float, n: float) -> float:
    """Start of combustion for a trial TDC ``d``: the angle after ``d - 60`` where the apparent
    heat release (``n``) last lies ``SOC_FRACTION`` of its whole rise above its minimum before its maximum; NaN
    without a rise (a motored cycle). The trace is pegged on its own compression first
    (:func:`_polytropic_dp`): the ``p dV`` term of the release takes an offset of the pressure as heat
    (a trace pegged 0.1 bar low releases heat all through the compression), and the processing's
    pegging is off wherever its frame is."""
    sel = (x_deg >= d_deg - 60.0) & (x_deg <= d_deg + 90.0)
    x, p = x_deg[sel], p_bar[sel] - _polytropic_dp(geom, x_deg, p_bar, d_deg, n)
    v = geom.cylinder_volume_m3(x - d_deg)
    pm, vm = 0.5 * (p[1:] + p[:-1]), 0.5 * (v[1:] + v[:-1])
    dq = n / (n - 1.0) * pm * np.diff(v) + vm * np.diff(p) / (n - 1.0)
    q = np.concatenate([[0.0], np.cumsum(dq)])
    i_min = int(np.argmin(q[:int(np.argmax(q)) + 1]))
    rise = q.max() - q[i_min]
    comp = -np.sum((pm * np.diff(v))[x[1:] <= d_deg])  # compression work over the same span, J
    if not (comp > 0.0 and rise > FIRED_HEAT_FRACTION * comp):  # (none: a dead channel, pegged to 0)
        return math.nan
    i_max = int(np.argmax(q))
    below = np.flatnonzero(q[i_min:i_max + 1] < q[i_min] + SOC_FRACTION * rise)
    if not below.size:  # a rise lost in the rounding of q
        return math.nan
    return float(x[i_min + below[-1]])  # the last angle below the threshold before the peak of the release


def analyse_fired_cycle(geom: EngineGeometry, x_deg: np.ndarray, p_bar: np.ndarray,
                        guess_deg: float, search_deg: tuple = (-25.0, 15.0),
                        steps_deg: tuple = (0.5, 0.1, 0.02)) -> dict[str, float] | str:
    """TDC position of one fired trace from its compression before combustion, or why not.

    The trace is fitted with ``p = C V(x - d)^-n + dp`` over a window fixed in the data,
    ``d - 100`` deg to ``SOC_MARGIN_DEG`` before the start of combustion; ``d`` is searched
    over ``guess + search_deg`` (then twice around the best, the window re-placed each time).

    Parameters
    ----------
    geom : EngineGeometry
    x_deg : ndarray
        Uniform angles of the trace (any origin), covering the window, deg.
    p_bar : ndarray
        Pressure at ``x_deg`` (pegged or not: ``dp`` absorbs a constant), bar.
    guess_deg : float
        Rough TDC position, e.g. the angle of peak pressure minus 10 deg.
    steps_deg : tuple of float
        The grids ``d`` is searched on, coarse to fine (each but the first over +-10 steps around
        the best of the one before).

    Returns
    -------
    dict or str
        ``{"tdc": d, "n": n, "soc": start of combustion, "window_end": ...}`` (deg, in the
        frame of ``x_deg``), or a reason string.
    """
    if not np.all(np.isfinite(p_bar)):
        return "incomplete trace (an excluded revolution or the end of the record)"
    d = guess_deg
    lo, hi = search_deg
    spacing = float(x_deg[1] - x_deg[0]) if x_deg.size > 1 else 1.0
    for level, step in enumerate(steps_deg):
        soc = _soc_deg(geom, x_deg, p_bar, d, 1.32)
        if not math.isfinite(soc):
            return "no combustion (no heat release: a motored cycle)"
        end = min(soc - SOC_MARGIN_DEG, d + FIRED_WINDOW_MAX_END_DEG)
        start = d - FIRED_WINDOW_START_DEG
        if end - start < FIRED_MIN_WINDOW_DEG:
            return f"combustion too early for a compression fit (start {soc - d:+.1f} deg from TDC)"
        win = (x_deg >= start) & (x_deg <= end)
        x, p = x_deg[win], p_bar[win]
        if level == 0:  # the coarse search only places the finer ones (+-10 of their steps about its best)
            thin = max(1, int(round(COARSE_FIT_SPACING_DEG / spacing)))
            x, p = x[::thin], p[::thin]
        grid = d + np.arange(lo, hi + 1e-9, step)
        rss = _polytropic_rss_grid(geom.cylinder_volume_m3(x[None, :] - grid[:, None]), p)
        j = int(np.argmin(rss))
        if j in (0, grid.size - 1):
            if step == steps_deg[0]:
                return f"compression fit failed (no minimum within {lo:+g}..{hi:+g} deg of {d:+.1f} deg)"
            j = min(max(j, 1), grid.size - 2)
        r0, r1, r2 = rss[j - 1], rss[j], rss[j + 1]  # vertex of the parabola through the best three
        den = r0 - 2 * r1 + r2
        # (the vertex stays within the bracket: a near-flat residual must not throw it far)
        d = float(grid[j] + (float(np.clip(0.5 * step * (r0 - r2) / den, -step, step)) if den > 0 else 0.0))
        lo, hi = -10 * step, 10 * step
    qf = _heat_fraction(geom, x_deg - d, p_bar)
    if not qf > FIRED_HEAT_FRACTION:  # with the TDC found, not the rough one
        return f"no combustion (heat release {100 * qf:.0f} % of the compression work: a motored cycle)"
    _, n = _polytropic_fit(geom.cylinder_volume_m3(x - d), p)
    return {"tdc": d, "n": n, "soc": soc - d, "window_end": end - d}


# ---- a whole processed recording ------------------------------------------------------------
def tdc_from_pressure(geom: EngineGeometry, first_index: int, step_deg: float, p_bar: np.ndarray, *,
                      processing_offset_deg: float = 0.0, expected_offset_deg: float | None = None,
                      cylinders: Sequence[int] | None = None) -> TdcResult:
    """Offsets of every usable cylinder-cycle of a continuous pressure record.

    Parameters
    ----------
    geom : EngineGeometry
    first_index : int
        Grid index of row 0 (angle ``first_index * step_deg``, processing frame).
    step_deg : float
    p_bar : ndarray (n, n_cylinders)
        Absolute pressure of every cylinder, NaN where not processed.
    processing_offset_deg : float
        The TDC offset the processing used (0 = the index frame).
    expected_offset_deg : float, optional
        Roughly where the offset is (e.g. an engine file's): the windows are centred on the
        TDCs it predicts, so an offset of many degrees is found as well as a small one.
        Default: ``processing_offset_deg`` (TDC where the processing put it).
    cylinders : sequence of int, optional
        1-based cylinder of each column (default 1..n_cylinders).
    """
    n, n_col = p_bar.shape
    cyls = list(cylinders or range(1, n_col + 1))
    expected = processing_offset_deg if expected_offset_deg is None else float(expected_offset_deg)
    shift = processing_offset_deg - expected  # expected TDC position after the nominal one, processing frame
    lo_deg, hi_deg = first_index * step_deg, (first_index + n - 1) * step_deg
    half = int(round(180.0 / step_deg))
    names = ("thermodynamic", "symmetry_raw", "symmetry", "loss_angle")
    per: dict[str, dict[int, list[float]]] = {k: {c: [] for c in cyls} for k in names}
    rejected: list[tuple[int, int, str]] = []
    for col, cyl in enumerate(cyls):
        tdc0 = geom.firing_tdc_deg[cyl - 1] + shift
        k_first = math.ceil((lo_deg + 180.0 - tdc0) / CYCLE_DEG)
        k_last = math.floor((hi_deg - 180.0 - tdc0) / CYCLE_DEG)
        for k in range(k_first, k_last + 1):
            centre_deg = CYCLE_DEG * k + tdc0
            centre = int(round(centre_deg / step_deg))
            # angles after the expected TDC of the rows around it
            x_local = step_deg * np.arange(centre - half, centre + half + 1) - centre_deg
            trace = p_bar[centre - half - first_index:centre + half + 1 - first_index, col]
            res = analyse_cylinder_cycle(geom, x_local, trace, float(nanmean(trace[:int(5 / step_deg)])))
            if isinstance(res, str):
                rejected.append((k, cyl, res))
                continue
            for key in names:
                val = res[key] if key == "loss_angle" else expected - res[key]
                per[key][cyl].append(val)
    found = [v for vals in per["thermodynamic"].values() for v in vals]
    if found:  # windows centred near +-180 deg put the offsets beyond it: a whole turn back, every method alike
        turn = float(np.median(found)) - _wrap_180(float(np.median(found)))
        for key in names[:3]:
            per[key] = {c: [v - turn for v in vals] for c, vals in per[key].items()}
    stats = {k: MethodStats(k, {c: np.asarray(v) for c, v in per[k].items()}) for k in names}
    return TdcResult(processing_offset_deg, stats["thermodynamic"], stats["symmetry_raw"], stats["symmetry"],
                     stats["loss_angle"], rejected, expected_offset_deg=expected)


def rejection_groups(rejected: Sequence[tuple[int, int, str]]) -> list[tuple[int, str]]:
    """``[(count, first reason), ...]`` of rejected cylinder-cycles, grouped by the reason's kind
    (its text before `` (``), most frequent first."""
    groups: dict[str, tuple[int, str]] = {}
    for _, _, reason in rejected:
        kind = reason.split(" (")[0]
        n, example = groups.get(kind, (0, reason))
        groups[kind] = (n + 1, example)
    return sorted(groups.values(), key=lambda g: -g[0])


def _continuous_pressure(blocks: Sequence[CylinderPressure]) -> tuple[int, float, np.ndarray] | None:
    """(first_index, step_deg, p_bar (n, n_cyl)) of CylinderPressure blocks, NaN in the gaps."""
    if not blocks:
        return None
    step = blocks[0].step_deg
    starts = [int(round(b.theta0_deg / step)) for b in blocks]
    first = min(starts)
    n = max(s + b.pressure_bar.shape[0] for s, b in zip(starts, blocks)) - first
    out = np.full((n, blocks[0].pressure_bar.shape[1]), np.nan)
    for s, b in zip(starts, blocks):
        out[s - first:s - first + b.pressure_bar.shape[0]] = b.pressure_bar
    return first, step, out


def find_tdc_offset(path: str | Path, *, calibration: EncoderCalibration | ToothCalibration | None = None,
                    expected_offset_deg: float = 0.0, step_deg: float = 0.1,
                    engine: EngineDescription | None = None, min_cycles: int = 10,
                    progress: bool = False, adc_clock_ppm: float = 0.0) -> TdcResult:
    """Process a motored recording on a fine grid and find its TDC offset by both methods.

    Parameters
    ----------
    path : path
        Raw recording (.mcap) of motored (fuel-cut) cycles with cylinder pressure.
    calibration : EncoderCalibration or ToothCalibration, optional
    expected_offset_deg : float
        Roughly where the offset is (an engine file's ``tdc_offset_deg``, or
        :attr:`FiredTdcResult.motored_offset_deg`): the recording is processed with it
        (``PipelineConfig.tdc_offset_deg``, whatever its metadata say), so that the pegging
        finds its BDCs near where they are, and the analysis windows are centred on the TDCs
        it places. 0 is the index frame (on a tooth wheel the wheel frame, 0 = tooth 0).
    step_deg : float
        Fine grid step, deg (it must divide 180).
    engine : EngineDescription, optional
        Overrides the recording's engine (its geometry and pegging; never its TDC offsets).
    min_cycles : int
        Fewer usable cycles per cylinder than this give a warning.
    progress : bool
        Show a progress bar over the file (:func:`crankpress.progress.bar`).
    adc_clock_ppm : float
        The ADC's clock against the counters' (:class:`~crankpress.process.adc.AdcCorrection`).

    Raises
    ------
    TdcError
        No usable cylinder-cycle (the reasons are in the message).
    """
    config, info, cont, skipped, _ = _index_frame_pressure(path, calibration=calibration, engine=engine,
                                                        step_deg=step_deg, progress=progress,
                                                        frame_offset_deg=expected_offset_deg,
                                                        adc_clock_ppm=adc_clock_ppm)
    tp = info.test_point
    if cont is None:
        raise TdcError(f"{path}: processing gave no cylinder pressure (too short, or every revolution "
                       f"excluded{': ' + skipped[0] if skipped else ''})")
    # columns: the indicated cylinders in order (a pipeline with partial indication names them)
    res = tdc_from_pressure(config.geometry, *cont, processing_offset_deg=expected_offset_deg,
                            expected_offset_deg=expected_offset_deg, cylinders=getattr(config, "cylinders", None))
    res.mode, res.speed_rpm = tp.get("mode"), tp.get("speed_rpm")
    first, step, p_bar = cont
    order = channel_order_problem(first, step, p_bar, config.cycles_config().firing_tdc_deg,
                                  getattr(config, "cylinders", None))
    if order is not None:  # each cylinder's window then holds another's peak: no TDC to measure
        raise TdcError(f"{path}: {order}")
    if skipped:
        res.warnings.append(f"{plural(len(skipped), 'revolution')} excluded by processing, e.g. {skipped[0]}")
    if res.mode is not None and res.mode != "motored":
        res.warnings.append(f"the recording's test_point.mode is {res.mode!r}, not 'motored'")
    fired = sum(r.startswith("fired") for _, _, r in res.rejected)
    if fired:
        res.warnings.append(f"{fired} cylinder-cycles show a heat release (fired): record with the fuel cut")
    if res.thermodynamic.n == 0:
        groups = "; ".join(f"{n} x {example}" for n, example in rejection_groups(res.rejected))
        mode = f" The recording's test_point.mode is {res.mode!r}." if res.mode not in (None, "motored") else ""
        raise TdcError(f"{path}: no usable motored cylinder-cycle ({len(res.rejected)} rejected: {groups}).{mode} "
                       "Record motored (fuel-cut) cycles with cylinder pressure, e.g. `crankpress record --motored`")
    few = [c for c, v in res.thermodynamic.per_cylinder.items() if len(v) < min_cycles]
    if few:
        res.warnings.append(f"fewer than {min_cycles} usable cycles on cylinder(s) "
                            f"{', '.join(map(str, few))}: the spread is poorly known; record more cycles")
    return res


# ---- fired recordings: `crankpress process` without a stated offset, `crankpress tdc --fired` ----
#: Largest per-cycle spread (std) of a fired estimate that is used, deg: more and the
#: compression before combustion does not fix TDC (too noisy a trace, too early a combustion).
FIRED_MAX_STD_DEG = 2.0
#: Fewest cylinder-cycles a fired estimate needs.
FIRED_MIN_CYCLES = 3
#: Largest accepted difference between the loss-angle and the symmetry estimate of motored cycles, deg
#: (``crankpress tdc --tolerance``, and ``process`` on motored cycles without a stated offset).
METHODS_TOLERANCE_DEG = 0.2
#: A cylinder-cycle whose fired estimate lies more than this many robust standard deviations
#: (1.4826 x the median absolute deviation, at least ``FIRED_OUTLIER_FLOOR_DEG``) from the median
#: of all is a failed fit and is left out: a window that ends well before TDC lets the exponent
#: trade against the TDC (a shallow valley of the residual), and the odd cycle slides along it.
FIRED_OUTLIER_SIGMAS = 4.0
FIRED_OUTLIER_FLOOR_DEG = 0.25


@dataclass
class FiredTdcResult:
    """The offset from fired cycles (``crankpress tdc --fired``, ``crankpress process``)."""

    offsets: MethodStats  # per cylinder-cycle offset, deg
    rejected: list = field(default_factory=list)  # (cycle, cylinder, reason)
    #: offsets of the cylinder-cycles found motored (:func:`pressure_asymmetry`), from their symmetry
    #: axis: rough (the axis lies before TDC by the loss angle), for centring the motored method
    motored_axes: MethodStats = field(default_factory=lambda: MethodStats("motored", {}))
    n_classified: int = 0  # cylinder-cycles whose asymmetry was measured
    warnings: list = field(default_factory=list)
    mode: str | None = None
    speed_rpm: float | None = None
    soc_deg: float = math.nan  # median start of combustion found, deg after TDC
    channel_order: str | None = None  # why the channels do not fit the firing order (channel_order_problem)
    method: str = ("polytropic compression fit before combustion (p = C V^-n + dp, "
                   f"TDC - {FIRED_WINDOW_START_DEG:g} deg to {SOC_MARGIN_DEG:g} deg before the start of combustion)")

    @property
    def offset_deg(self) -> float:
        """Median over cylinder-cycles (robust to the odd failed fit), wrapped into (-180, 180]."""
        v = self.offsets.values_deg
        return _wrap_180(float(np.median(v))) if v.size else math.nan

    @property
    def std_deg(self) -> float:
        return self.offsets.std_deg

    @property
    def n(self) -> int:
        return self.offsets.n

    @property
    def n_motored(self) -> int:
        return self.motored_axes.n

    @property
    def is_motored(self) -> bool:
        """Whether most cylinder-cycles are motored by their pressure (:func:`pressure_asymmetry`),
        whatever the recording's metadata say."""
        return self.n_motored > 0 and 2 * self.n_motored >= self.n_classified

    @property
    def motored_offset_deg(self) -> float:
        """Rough offset of the motored cylinder-cycles (median over their symmetry axes), deg."""
        v = self.motored_axes.values_deg
        return _wrap_180(float(np.median(v))) if v.size else math.nan

    def usable(self) -> str | None:
        """None when the estimate may be used, else why not."""
        if self.channel_order is not None:
            return "the pressure channels do not peak in the stated firing order (its warning says how they do)"
        if self.is_motored:
            return (f"the pressure shows motored cycles ({self.n_motored} of {self.n_classified} cylinder-cycles "
                    f"symmetric about their peak within {100 * MOTORED_MAX_ASYMMETRY:g} %): no combustion to fit; "
                    "the motored method (`crankpress tdc` without --fired) applies")
        if self.n < FIRED_MIN_CYCLES:
            return (f"{plural(self.n, 'usable fired cylinder-cycle')} (fewer than {FIRED_MIN_CYCLES}; "
                    f"{len(self.rejected)} rejected)")
        if not self.std_deg <= FIRED_MAX_STD_DEG:
            return f"the cycles disagree (std {self.std_deg:.2f} deg over {self.n} cylinder-cycles, more than " \
                   f"{FIRED_MAX_STD_DEG:g})"
        return None


def _wrap_180(x_deg: float) -> float:
    """An angle in (-180, 180] deg: the encoder and tooth paths decide the firing revolution from
    the pressure, so an index offset is known modulo 360 deg."""
    return float(-((-x_deg + 180.0) % 360.0 - 180.0))


def _unwrapped(per: dict[int, list[float]]) -> dict[int, list[float]]:
    """``per``'s offsets (cylinder -> deg, each wrapped into (-180, 180]) moved by whole turns to lie
    within 180 deg of their circular mean, so that their median and spread are those of the angles: an
    offset near +-180 deg (a tooth 0 or an index half a turn from TDC) scatters across the wrap, and
    -179.8 and +179.9 deg, 0.3 deg apart, would count 359.7 apart."""
    allv = np.radians(np.concatenate([np.asarray(v, dtype=float) for v in per.values()])) if per else np.empty(0)
    if allv.size == 0:
        return per
    ref = math.degrees(math.atan2(float(np.sum(np.sin(allv))), float(np.sum(np.cos(allv)))))
    return {c: [ref + _wrap_180(v - ref) for v in vals] for c, vals in per.items()}


def _drop_outliers(per: dict[int, list[float]], cycle_of: dict[int, list[int]],
                   rejected: list[tuple[int, int, str]]) -> None:
    """Move the cylinder-cycles beyond ``FIRED_OUTLIER_SIGMAS`` robust deviations of the median of
    all (``per`` cylinder -> offsets, ``cycle_of`` cylinder -> their cycle numbers) into ``rejected``."""
    allv = np.concatenate([np.asarray(v) for v in per.values()]) if per else np.empty(0)
    if allv.size < FIRED_MIN_CYCLES:
        return
    med = float(np.median(allv))
    dev = np.array([_wrap_180(v - med) for v in allv])
    limit = FIRED_OUTLIER_SIGMAS * max(1.4826 * float(np.median(np.abs(dev))), FIRED_OUTLIER_FLOOR_DEG)
    for cyl, vals in per.items():
        keep = []
        for v, kc in zip(vals, cycle_of.get(cyl, [])):
            off = _wrap_180(v - med)
            if abs(off) <= limit:
                keep.append(v)
            else:
                rejected.append((kc, cyl, f"compression fit off the others (offset {v:+.2f} deg, {off:+.2f} from "
                                          f"the median, more than {limit:.2f}: the exponent traded against the TDC)"))
        per[cyl] = keep


def _binned_median(bin_of: np.ndarray, values: np.ndarray, n_bins: int) -> np.ndarray:
    """The median of the finite ``values`` of each bin ``0 .. n_bins - 1`` (``bin_of``), NaN for an empty
    bin: ``np.median`` of each bin's values bit for bit (the middle one, or the mean of the middle two)."""
    order = np.lexsort((values, bin_of))  # by bin, then by value
    ks, ps = bin_of[order], values[order]
    bounds = np.searchsorted(ks, np.arange(n_bins + 1))
    count = np.diff(bounds)
    full = count > 0
    lo, hi = bounds[:-1][full] + (count[full] - 1) // 2, bounds[:-1][full] + count[full] // 2
    out = np.full(n_bins, np.nan)
    out[full] = (ps[lo] + ps[hi]) / 2.0
    return out


def _folded_peak_deg(theta_deg: np.ndarray, p_bar: np.ndarray, tdc0_deg: float, step_deg: float) -> float | None:
    """The angle of the peak of the median cycle of one cylinder's record (``p_bar`` at ``theta_deg``,
    folded every 720 deg from its nominal firing TDC ``tdc0_deg``) after that TDC, deg (0..720); None
    without a finite sample."""
    per_cycle = int(round(CYCLE_DEG / step_deg))
    k = np.rint(np.mod(theta_deg - tdc0_deg, CYCLE_DEG) / step_deg).astype(np.int64) % per_cycle
    ok = np.isfinite(p_bar)
    if not ok.any():
        return None
    folded = _binned_median(k[ok], p_bar[ok], per_cycle)
    if not np.isfinite(folded).any():
        return None
    return float(np.nanargmax(folded)) * step_deg


#: A fired record whose median peaks put the TDC further than this from where its frame does is pegged
#: again about the TDC they put it at before the fired fit (:func:`find_fired_tdc_offset`), deg. Set
#: before looking at data: the processing pegged it in its own frame (the polytropic fit 100 to 30 deg
#: before TDC), and a frame 20 deg off reaches within 10 deg of the TDC, into combustion, so that the
#: apparent heat release starts at once and every cycle is rejected (a tooth wheel's gap can lie
#: anywhere: a frame 78 deg off rejected 459 of 470 cylinder-cycles as "combustion too early").
REPEG_SHIFT_DEG = 20.0


def _rough_tdc_shift_deg(geom: EngineGeometry, first_index: int, step_deg: float, p_bar: np.ndarray,
                         cylinders: Sequence[int] | None) -> float | None:
    """How far after its nominal place the firing TDC lies, roughly: the median over the columns of
    10 deg before the peak of each cylinder's median cycle, deg (in (-360, 360]); None without one."""
    theta = step_deg * (first_index + np.arange(p_bar.shape[0]))
    shifts = []
    for col, cyl in enumerate(cylinders or range(1, p_bar.shape[1] + 1)):
        x_pk = _folded_peak_deg(theta, p_bar[:, col], geom.firing_tdc_deg[cyl - 1], step_deg)
        if x_pk is not None:
            shifts.append(float(_wrap_360(x_pk - 10.0)))
    return float(np.median(shifts)) if shifts else None


def fired_tdc_from_pressure(geom: EngineGeometry, first_index: int, step_deg: float, p_bar: np.ndarray, *,
                            cylinders: Sequence[int] | None = None,
                            steps_deg: tuple = (0.5, 0.1, 0.02), frame_offset_deg: float = 0.0) -> FiredTdcResult:
    """Offset of every usable fired cylinder-cycle of a continuous record in the index frame (or in the
    frame of the TDC offset ``frame_offset_deg``: the offsets are still the index's, deg).

    Each cylinder's TDC is first placed roughly, 10 deg before the angle of the peak of its
    median cycle (the record folded every 720 deg from its nominal firing TDC), then every
    cycle is fitted by :func:`analyse_fired_cycle` around that.

    Parameters
    ----------
    geom : EngineGeometry
    first_index, step_deg, p_bar, cylinders
        As :func:`tdc_from_pressure` (processed with offset 0).
    steps_deg : tuple of float
        The search grids of :func:`analyse_fired_cycle`.
    frame_offset_deg : float
        The TDC offset ``p_bar`` was processed with (0: the index frame).
    """
    n, n_col = p_bar.shape
    cyls = list(cylinders or range(1, n_col + 1))
    per: dict[int, list[float]] = {c: [] for c in cyls}
    motored: dict[int, list[float]] = {c: [] for c in cyls}
    cycle_of: dict[int, list[int]] = {}
    n_classified = 0
    socs: list[float] = []
    rejected: list[tuple[int, int, str]] = []
    half = int(round(180.0 / step_deg))
    theta = step_deg * (first_index + np.arange(n))
    for col, cyl in enumerate(cyls):
        tdc0 = geom.firing_tdc_deg[cyl - 1]
        x_pk = _folded_peak_deg(theta, p_bar[:, col], tdc0, step_deg)
        if x_pk is None:
            continue
        guess = x_pk - 10.0  # fired: the peak lies some 5..20 deg after TDC
        k_first = math.ceil((theta[0] + 180.0 - tdc0 - guess) / CYCLE_DEG)
        k_last = math.floor((theta[-1] - 180.0 - tdc0 - guess) / CYCLE_DEG)
        for kc in range(k_first, k_last + 1):
            centre = tdc0 + guess + CYCLE_DEG * kc
            i0 = int(round(centre / step_deg)) - first_index
            trace = p_bar[i0 - half:i0 + half + 1, col]
            x_local = step_deg * np.arange(-half, half + 1) + (step_deg * (i0 + first_index) - centre)
            if np.all(np.isfinite(trace)):
                asym, axis = pressure_asymmetry(x_local, trace)
                if math.isfinite(asym):
                    n_classified += 1
                    if asym < MOTORED_MAX_ASYMMETRY:
                        motored[cyl].append(_wrap_180(frame_offset_deg - (guess + axis)))
                        rejected.append((kc, cyl, f"motored (the trace departs {100 * asym:.1f} % of its rise from "
                                                  f"its mirror image about {axis:+.1f} deg; fired: more than "
                                                  f"{100 * MOTORED_MAX_ASYMMETRY:g} %)"))
                        continue
            res = analyse_fired_cycle(geom, x_local, trace, 0.0, steps_deg=steps_deg)
            if isinstance(res, str):
                rejected.append((kc, cyl, res))
                continue
            # TDC at theta = centre + res["tdc"] = nominal tdc0 - offset (index frame)  ->  offset
            per[cyl].append(_wrap_180(frame_offset_deg - (guess + res["tdc"])))
            socs.append(res["soc"])
            cycle_of.setdefault(cyl, []).append(kc)
    per, motored = _unwrapped(per), _unwrapped(motored)
    _drop_outliers(per, cycle_of, rejected)
    stats = MethodStats("fired", {c: np.asarray(v) for c, v in per.items()})
    return FiredTdcResult(stats, rejected, soc_deg=float(np.median(socs)) if socs else math.nan,
                          motored_axes=MethodStats("motored", {c: np.asarray(v) for c, v in motored.items()}),
                          n_classified=n_classified)


def _index_frame_pressure(path: str | Path, *, calibration: EncoderCalibration | ToothCalibration | None,
                          engine: EngineDescription | None, step_deg: float, progress: bool = False,
                          frame_offset_deg: float = 0.0, adc_clock_ppm: float = 0.0, again: bool = False) -> tuple:
    """Process ``path`` in the index frame (``frame_offset_deg`` = 0), or with that TDC offset:
    (config, info, continuous pressure or None, excluded-revolution details, the
    :class:`PressureSample` of the run); ``progress``: with a progress bar (``again``: labelled as the
    second pass, in the frame of ``frame_offset_deg``); ``adc_clock_ppm`` and ``engine``'s channel
    scalings: the analogue blocks' :func:`~crankpress.process.adc.adc_correction`."""
    from ..progress import bar, track_data
    from ..recording import blocks as B
    from ..recording.info import RecordingInfo
    from ..recording.reader import open_recording
    from .adc import adc_correction
    from .coalesce import coalesce
    from .offline import COALESCE_S, raw_topics, read_blocks
    from .pipeline import PipelineConfig, run

    rec = open_recording(path)
    info = RecordingInfo.from_recording(rec)
    try:
        adc = adc_correction(info, engine if engine is not None else info.engine, adc_clock_ppm)
    except ValueError as e:
        raise TdcError(str(e)) from None
    try:
        topics = raw_topics(info)
    except ValueError as e:
        raise TdcError(str(e)) from None
    config = PipelineConfig.for_recording(info, engine=engine, calibration=calibration, step_deg=step_deg,
                                          tdc_offset_deg=frame_offset_deg, cylinder_tdc_offset_deg=None)
    pressure: list = []
    skipped: list[str] = []
    sample = PressureSample(len(config.cycles_config().indicated) if config.with_pressure else 1)
    t0_ns, t1_ns = rec.time_range_ns()
    label = f"analysing {Path(path).name}" + (f" again, TDC near {frame_offset_deg:+.0f} deg" if again else "")
    with bar((t1_ns - t0_ns) / 1e9, label, quiet=not progress) as shown:
        raw = coalesce(read_blocks(rec, topics, adc=adc), COALESCE_S)
        for d in run(track_data(raw, shown, every_s=0.5), config):
            sample(d)
            if isinstance(d, B.CylinderPressure):
                pressure.append(d)
            elif isinstance(d, B.Marker) and d.kind == "excluded_revolution":
                skipped.append(d.detail)
    return config, info, _continuous_pressure(pressure), skipped, sample


def find_fired_tdc_offset(path: str | Path, *, calibration: EncoderCalibration | ToothCalibration | None = None,
                          engine: EngineDescription | None = None, step_deg: float = 0.2,
                          progress: bool = False, adc_clock_ppm: float = 0.0,
                          clock_check: bool = True) -> FiredTdcResult:
    """Process a fired recording in the index (or wheel) frame and estimate its TDC offset
    from the compression before combustion (:func:`fired_tdc_from_pressure`); ``adc_clock_ppm``:
    the ADC's clock against the counters' (:class:`~crankpress.process.adc.AdcCorrection`).

    Where the median cycles' peaks put the TDC more than :data:`REPEG_SHIFT_DEG` from the frame, the
    processing pegged the traces in a frame far from their TDC, which bends them within the cycle;
    the recording is then processed again in the frame of the TDC the peaks give (a few degrees off:
    the estimate does not depend on the frame within +-10 deg), and fitted there.

    The estimate is the median over the whole record; an ADC clock that drifts against the crank moves the
    TDC from cycle to cycle, so with ``clock_check`` the warnings carry :func:`clock_drift_warning`'s (``process``
    makes that check at the end of its own run, and leaves it out here).

    Raises
    ------
    TdcError
        No cylinder pressure came out of processing.
    """
    def processed(frame_offset_deg: float) -> tuple:
        config, info, cont, skipped, sample = _index_frame_pressure(path, calibration=calibration, engine=engine,
                                                                    step_deg=step_deg, progress=progress,
                                                                    frame_offset_deg=frame_offset_deg,
                                                                    adc_clock_ppm=adc_clock_ppm,
                                                                    again=frame_offset_deg != 0.0)
        if cont is None:
            raise TdcError(f"{path}: processing gave no cylinder pressure (no pressure channel, too short, or every "
                           f"revolution excluded{': ' + skipped[0] if skipped else ''})")
        first, step, p_bar = cont
        return config, info, cont, skipped, sample, _rough_tdc_shift_deg(config.geometry, first, step, p_bar,
                                                                         config.cylinders)

    frame = 0.0
    config, info, cont, skipped, sample, shift = processed(frame)
    if shift is not None and abs(shift) > REPEG_SHIFT_DEG:
        frame = _wrap_180(frame - shift)  # the TDC lies ``shift`` after where the frame puts it
        config, info, cont, skipped, sample, shift = processed(frame)
    first, step, p_bar = cont
    fitted = p_bar
    if shift is not None and abs(shift) > REPEG_SHIFT_DEG:  # (not expected in the frame the peaks gave)
        fitted = _repegged(config.geometry, first, step, p_bar, config.cylinders, shift_deg=shift)
    res = fired_tdc_from_pressure(config.geometry, first, step, fitted, cylinders=config.cylinders,
                                  frame_offset_deg=frame)
    res.channel_order = channel_order_problem(first, step, p_bar, config.cycles_config().firing_tdc_deg,
                                              config.cylinders)
    if res.channel_order is not None:
        res.warnings.append(res.channel_order)
    tp = info.test_point
    res.mode, res.speed_rpm = tp.get("mode"), tp.get("speed_rpm")
    if res.mode is not None and (res.mode == "motored") != res.is_motored and res.n_classified:
        res.warnings.append(f"the recording's test_point.mode is {res.mode!r}, but {res.n_motored} of "
                            f"{res.n_classified} cylinder-cycles are motored by their pressure; the pressure decides")
    if skipped:
        res.warnings.append(f"{plural(len(skipped), 'revolution')} excluded by processing, e.g. {skipped[0]}")
    if clock_check and res.channel_order is None and not res.is_motored and config.kind != "angle":
        indicated = config.cycles_config().indicated
        drift = clock_drift_warning(config.geometry, sample.blocks, list(sample.tail), indicated,
                                    recorded_adc_rate_hz(info.metadata), CLOCK_DRIFT_FIX,
                                    tdc_speed_ratio=sample.tdc_speed_ratio(config.geometry, indicated),
                                    applied_ppm=adc_clock_ppm)
        if drift is not None:  # (the offset is the median over the drift: right in the record's middle only)
            res.warnings.append(f"{drift}; the TDC offset estimated here is the median over the drift, "
                                "measure it again with that --adc-clock-ppm")
    return res


# ---- a stated offset against the fired cycles (crankpress process) -------------------------------
#: A stated TDC offset further than this from the fired-cycle estimate is warned about, deg. The
#: estimator's error (docs/processing-pressure.md, "From fired cycles"): -0.54 .. +0.08 deg on the
#: simulator's fired recordings, plus up to -0.9 deg of bias from wall heat loss and blow-by on a real
#: engine (or +0.9 deg from a sensor's thermal shock), so |error| <= 1.5 deg; the median of at least
#: FIRED_MIN_CYCLES cylinder-cycles whose spread is at most FIRED_MAX_STD_DEG (2 deg) is off by at most
#: 2 / sqrt(3) = 1.2 deg more at one standard error. 3 deg clears both (2.7 deg), and an offset wrong by
#: 3 deg moves IMEP by several percent.
TDC_DISAGREE_DEG = 3.0
#: Cylinder-cycles the check fits (of the first engine cycles of the record): FIRED_MIN_CYCLES with
#: room for two rejected ones.
TDC_CHECK_CYLINDER_CYCLES = FIRED_MIN_CYCLES + 2
#: The check's search grids, deg: its threshold is 3 deg, so the estimate need not be finer than
#: 0.2 deg (half the fits of ``crankpress tdc --fired``'s 0.5, 0.1, 0.02 deg).
TDC_CHECK_STEPS_DEG = (1.0, 0.2)


@dataclass
class PressureSample:
    """A listener of the chain keeping the first and the last engine cycles of
    :class:`~crankpress.recording.blocks.CylinderPressure` (for :func:`stated_offset_warning` and
    :func:`clock_drift_warning`): at each end enough for :data:`TDC_CHECK_CYLINDER_CYCLES` of
    ``n_cylinders`` indicated cylinders, and one more (a cylinder-cycle's window reaches into the
    engine cycles beside it). ``tail`` holds the last ones not in ``blocks``."""

    n_cylinders: int = 1
    blocks: list = field(default_factory=list)
    tail: collections.deque = field(default_factory=collections.deque)
    #: The kinematics that carry the first cycles, and the last few (the crank speed at their TDCs).
    kinematics: list = field(default_factory=list)
    kinematics_tail: collections.deque = field(default_factory=lambda: collections.deque(maxlen=3))

    @property
    def limit(self) -> int:
        """Engine cycles kept at each end."""
        return 1 + math.ceil(TDC_CHECK_CYLINDER_CYCLES / max(self.n_cylinders, 1))

    def __call__(self, block: object) -> None:
        from ..recording.blocks import CylinderPressure, Kinematics

        if isinstance(block, Kinematics):  # released after the pressure they carry: keep the first three
            if len(self.kinematics) < 3:
                self.kinematics.append(block)
            self.kinematics_tail.append(block)
            return
        if not isinstance(block, CylinderPressure):
            return
        if len(self.blocks) < self.limit:
            self.blocks.append(block)
            return
        self.tail.append(block)
        if len(self.tail) > self.limit:
            self.tail.popleft()

    def tdc_speed_ratio(self, geom: EngineGeometry, cylinders: Sequence[int] | None) -> float:
        """The crank speed at the firing TDCs of the kept cycles over the mean speed between the first and
        the last, 1 when not known: what turns a drift measured in crank degrees at TDC into one in time
        (the crank turns slower through a firing TDC than on average: 2-3 % on a three-cylinder)."""
        at_tdc = [w for blocks, kin in ((self.blocks, self.kinematics), (self.tail, self.kinematics_tail))
                  if (w := _speed_at_tdcs_deg_s(geom, blocks, kin, cylinders)) is not None]
        if len(at_tdc) != 2 or not self.blocks or not self.tail:
            return 1.0
        dt = float(np.mean([b.time_s for b in self.tail])) - float(np.mean([b.time_s for b in self.blocks]))
        turned = float(np.mean([b.theta0_deg for b in self.tail])) - float(np.mean([b.theta0_deg for b in self.blocks]))
        if not (dt > 0 and turned > 0):
            return 1.0
        return float(np.mean(at_tdc)) / (turned / dt)


def _speed_at_tdcs_deg_s(geom: EngineGeometry, blocks: Sequence, kinematics: Sequence,
                         cylinders: Sequence[int] | None) -> float | None:
    """The mean crank speed at the firing TDCs of the indicated cylinders in ``blocks``' engine cycles,
    from ``kinematics`` (deg/s); None where they do not cover them."""
    found: list[float] = []
    for b in blocks:
        cyls = list(cylinders or range(1, b.pressure_bar.shape[1] + 1))
        for cyl in cyls:
            tdc = geom.firing_tdc_deg[cyl - 1]
            angle = tdc + CYCLE_DEG * math.ceil((b.theta0_deg - tdc) / CYCLE_DEG)
            for k in kinematics:  # sample x of the grid (first_index + i) step + frame_offset, linear between two
                x = (angle - k.frame_offset_deg) / k.step_deg - k.first_index
                if len(k) > 1 and 0.0 <= x <= len(k) - 1:
                    i = min(int(x), len(k) - 2)
                    w = k.omega_rad_s
                    found.append(math.degrees(float(w[i] + (x - i) * (w[i + 1] - w[i]))))
                    break
    return float(np.mean(found)) if found else None


def _repegged(geom: EngineGeometry, first_index: int, step_deg: float, p_bar: np.ndarray,
              cylinders: Sequence[int] | None, shift_deg: float = 0.0) -> np.ndarray:
    """``p_bar`` with every cylinder-cycle pegged again in a frame of its own: its TDC guessed 10 deg
    before its peak (within 90 deg of the nominal TDC moved by ``shift_deg``), a polytropic compression
    ``C V^-1.32 + dp`` fitted from 100 to 30 deg before it (:func:`_polytropic_dp`) and ``dp`` taken off.
    The pegging of the processing was done in the frame of the stated offset, and if that is wrong, so is its pegging,
    which makes the apparent heat release start far too early (:func:`_soc_deg`) and rejects every cycle."""
    out = p_bar.copy()
    n, n_col = p_bar.shape
    theta = step_deg * (first_index + np.arange(n))
    for col, cyl in enumerate(cylinders or range(1, n_col + 1)):
        tdc0 = geom.firing_tdc_deg[cyl - 1]
        for k in range(math.floor((theta[0] - tdc0 - shift_deg) / CYCLE_DEG),
                       math.ceil((theta[-1] - tdc0 - shift_deg) / CYCLE_DEG) + 1):
            c = tdc0 + shift_deg + CYCLE_DEG * k
            near = np.flatnonzero(np.abs(theta - c) <= 90.0)
            if near.size < 2 or not np.all(np.isfinite(p_bar[near, col])):
                continue
            g = theta[near[int(np.argmax(p_bar[near, col]))]] - 10.0
            dp = _polytropic_dp(geom, theta, p_bar[:, col], g, 1.32)
            span = (theta >= c - 360.0) & (theta < c + 360.0)
            out[span, col] -= dp
    return out


def fired_check(geom: EngineGeometry, blocks: Sequence[CylinderPressure],
                cylinders: Sequence[int] | None) -> FiredTdcResult | None:
    """The fired-cycle TDC estimate of the checks below from ``blocks`` (a few consecutive engine
    cycles, each cylinder-cycle pegged again in a frame of its own, :data:`TDC_CHECK_STEPS_DEG`);
    None without blocks."""
    cont = _continuous_pressure(blocks)
    if cont is None:
        return None
    first, step, p = cont
    return fired_tdc_from_pressure(geom, first, step, _repegged(geom, first, step, p, cylinders), cylinders=cylinders,
                                   steps_deg=TDC_CHECK_STEPS_DEG)


def stated_offset_warning(geom: EngineGeometry, stated_deg: float, blocks: Sequence[CylinderPressure],
                          cylinders: Sequence[int] | None, fix: str, *,
                          fired: FiredTdcResult | None = None) -> str | None:
    """A warning when the fired cycles of ``blocks`` (processed with the stated offset) put the TDC
    more than :data:`TDC_DISAGREE_DEG` from where ``stated_deg`` puts it, else None (also for motored
    cycles, and when no fired estimate is usable: too few or too scattered cycles).

    The blocks are in the frame of the stated offset, so :func:`fired_tdc_from_pressure` measures the
    residual: the estimate is ``stated + residual``. ``fix``: the command that makes it right.
    ``fired``: :func:`fired_check` of ``blocks``, when the caller has it already.
    """
    res = fired if fired is not None else fired_check(geom, blocks, cylinders)
    if res is None or res.usable() is not None or not abs(res.offset_deg) > TDC_DISAGREE_DEG:
        return None
    estimate = _wrap_180(stated_deg + res.offset_deg)
    return (f"the stated tdc_offset_deg = {stated_deg:+.2f} deg disagrees with the fired-cycle estimate "
            f"{estimate:+.2f} deg ({res.n} cylinder-cycles, spread {res.std_deg:.2f} deg; more than "
            f"{TDC_DISAGREE_DEG:g} deg apart): every angle and IMEP may be wrong; check it with `{fix}`")


def unknown_offset_warning(results: Sequence[FiredTdcResult | None], frame: str, fix: str) -> str:
    """The warning of a run processed without a TDC offset (live ``record --process``): its figures
    count from ``frame`` and are flagged TDC_UNKNOWN; where the fired cycles kept for the checks pin it
    down (``results``: :func:`fired_check` of the first and of the last cycles, in that frame), the
    offset they give (the mean of the usable ones by their cylinder-cycles); then ``fix``."""
    usable = [r for r in results if r is not None and r.usable() is None]
    head = (f"no tdc_offset_deg stated: the figures count from {frame}, so every angle, IMEP and the pegging "
            "are off by the offset (each cycle flagged TDC_UNKNOWN)")
    if not usable:
        return f"{head}; {fix}"
    n = sum(r.n for r in usable)
    ref = usable[0].offset_deg
    estimate = _wrap_180(ref + sum(_wrap_180(r.offset_deg - ref) * r.n for r in usable) / n)
    return (f"{head}; the fired cycles kept for the checks put TDC at about {estimate:+.1f} deg "
            f"({plural(n, 'cylinder-cycle')}); {fix}")


#: The median pressure peak of fired cycles lies this far after firing TDC, at most, deg (and not more
#: than the same before it: a misfire peaks at TDC): beyond, an export's zero is searched where the peaks
#: put the TDC (:func:`angle_zero_warning`). Set before looking at data: a fired peak lies 5-25 deg after
#: TDC, a late-phased or retarded one up to 35.
PEAK_AFTER_TDC_MAX_DEG = 40.0
#: Where the fired check of an export re-fits its cycles after a misplaced zero: the peaks this far after
#: the TDC it assumes, deg (the fit searches -25..+15 deg about it).
PEAK_AFTER_TDC_TYPICAL_DEG = 10.0


def angle_zero_warning(geom: EngineGeometry, zero_deg: float, blocks: Sequence[CylinderPressure],
                       cylinders: Sequence[int] | None) -> str | None:
    """A warning when the fired cycles of an angle-domain export (``blocks``, processed in the frame
    that the mapping's ``[angle] zero_deg`` gives) put the firing TDC of cylinder 1 more than
    :data:`TDC_DISAGREE_DEG` from where ``zero_deg`` does, else None (also for motored cycles and when
    no estimate is usable).

    An export's zero is whatever its indicating system was set to (often the gas-exchange TDC, or a
    TDC offset entered there); a wrong one moves every angle, MFB and the IMEP (25 deg: net IMEP
    +125 %) while Pmax barely changes. The estimate is :func:`fired_check`'s; where the pressure peaks
    lie further from the assumed TDCs than :data:`PEAK_AFTER_TDC_MAX_DEG` (a zero hundreds of degrees
    off, the gas-exchange TDC's 360), beyond the fit's search range, the cycles are fitted where the
    peaks put the TDC. The warning gives the ``zero_deg`` to set.
    """
    peak = _peak_after_tdc_deg(geom, blocks, cylinders)
    shift_deg = 0.0
    if peak is None or -PEAK_AFTER_TDC_MAX_DEG <= peak <= PEAK_AFTER_TDC_MAX_DEG:
        res = fired_check(geom, blocks, cylinders)
        if res is None or res.usable() is not None:
            return None
    else:  # (a fit there could fit the cycle 360 deg away, and the offset is known modulo 360 deg)
        step = blocks[0].step_deg
        shift_deg = step * round((peak - PEAK_AFTER_TDC_TYPICAL_DEG) / step)
        res = fired_check(geom, [replace(b, theta0_deg=b.theta0_deg - shift_deg) for b in blocks], cylinders)
        if res is None or res.usable() is not None:
            return (f"the pressure peaks lie {peak:+.0f} deg from the firing TDCs that the export's zero_deg = "
                    f"{zero_deg:g} deg puts them at (a fired peak lies 5-25 deg after its TDC) and no fired-cycle "
                    "estimate fits: every angle, IMEP and MFB may be wrong; check zero_deg in the mapping's [angle] "
                    "table (the file's angle of the firing TDC of cylinder 1)")
    # the residual r of fired_tdc_from_pressure: the TDC lies -r deg after where the frame puts it
    after_deg = shift_deg - res.offset_deg
    if not abs(after_deg) > TDC_DISAGREE_DEG:
        return None
    new_zero = float(_wrap_360(zero_deg + after_deg))
    half = f" ({after_deg:+.0f} deg: the gas-exchange TDC taken for the firing one?)" if abs(
        abs(after_deg) - 360.0) < 20.0 else ""
    return (f"the export's zero_deg = {zero_deg:g} deg disagrees with its fired cycles: they put the firing TDC of "
            f"cylinder 1 at {new_zero:.1f} deg of the file's angle, {after_deg:+.1f} deg from it{half} "
            f"({res.n} cylinder-cycles, spread {res.std_deg:.2f} deg): every angle, the pegging, net IMEP and MFB "
            f"are off; set zero_deg = {new_zero:.1f} in the mapping's [angle] table and import again (or check it "
            "with the indicating system's TDC setting)")


#: A fired-cycle TDC that moves by more than this from the first engine cycles of a record to its last
#: is warned about as a clock drift, deg (and by more than CLOCK_DRIFT_SIGMAS standard errors of the
#: difference). Set before looking at data: both estimates share the estimator's bias (wall heat, blow-by),
#: so only its noise and a change of the engine's state remain, a few tenths of a degree; a drift of 1 deg
#: at the end is 0.5 deg on average, about 1 % of net IMEP.
CLOCK_DRIFT_MIN_DEG = 1.0
CLOCK_DRIFT_SIGMAS = 4.0


#: A fit of the last cycles that fails is made again where their peaks have moved to, when that is further
#: than this from the first cycles' (the fit searches -25..+15 deg about the expected TDC), deg.
PEAK_SHIFT_REFIT_DEG = 10.0


def _peak_after_tdc_deg(geom: EngineGeometry, blocks: Sequence[CylinderPressure],
                        cylinders: Sequence[int] | None) -> float | None:
    """The median angle of the pressure peaks of ``blocks`` after their cylinders' firing TDCs, deg (every
    engine cycle and column with a peak :data:`CHANNEL_PEAK_RISE_BAR` above its median); None without one."""
    at: list[float] = []
    for b in blocks:
        cyls = list(cylinders or range(1, b.pressure_bar.shape[1] + 1))
        for col, cyl in enumerate(cyls):
            seg = b.pressure_bar[:, col]
            if not np.all(np.isfinite(seg)) or not seg.max() - np.median(seg) > CHANNEL_PEAK_RISE_BAR:
                continue
            peak = b.theta0_deg + b.step_deg * int(np.argmax(seg))
            at.append(float(_wrap_360(peak - geom.firing_tdc_deg[cyl - 1])))
    return float(np.median(at)) if at else None


def _median_se_deg(res: FiredTdcResult) -> float:
    """Standard error of the median offset of ``res``, deg (1.25 sigma / sqrt(n): a median's)."""
    return 1.25 * res.std_deg / math.sqrt(max(res.n, 1))


#: What the fired-cycle estimate is known to be off by (said beside it by ``tdc --fired`` and ``process``).
FIRED_KNOWN_BIAS = ("on the simulator's fired cycles -0.5..+0.1 deg; heat loss and blow-by before combustion (not "
                    "simulated) put it early by up to about the motored loss angle (0.5..1 deg), a sensor's thermal "
                    "shock late (+0.9 deg at 0.3 bar, +2.1 at 0.5 bar, +4.0 at 1 bar; docs/processing-pressure.md)")


#: What :func:`clock_drift_warning` advises to set when the ADC's clock drifts against the counters'.
CLOCK_DRIFT_FIX = ("the ADC's sample rate (an import's `[analog] sample_rate_hz`) or put the counters and the ADC "
                   "on one clock")


def recorded_adc_rate_hz(metadata: dict) -> float | None:
    """The ADC's sample rate a recording's ``sensors.adc`` states, Hz (None when it states none)."""
    sensors = metadata.get("sensors")
    adc_meta = sensors.get("adc") if isinstance(sensors, dict) else None
    rate = adc_meta.get("sample_rate_hz") if isinstance(adc_meta, dict) else None
    return float(rate) if isinstance(rate, (int, float)) and rate > 0 else None


def clock_drift_warning(geom: EngineGeometry, first_blocks: Sequence[CylinderPressure],
                        last_blocks: Sequence[CylinderPressure], cylinders: Sequence[int] | None,
                        sample_rate_hz: float | None, fix: str, *,
                        first: FiredTdcResult | None = None, last: FiredTdcResult | None = None,
                        tdc_speed_ratio: float = 1.0, applied_ppm: float = 0.0) -> str | None:
    """A warning when the fired-cycle TDC of the last engine cycles lies more than
    :data:`CLOCK_DRIFT_MIN_DEG` (and :data:`CLOCK_DRIFT_SIGMAS` standard errors) from that of the first,
    else None (also when either estimate is unusable, or the two samples overlap).

    The pressure is placed on the crank by time: an ADC whose sample clock runs ``e`` off the rate
    it states (a rate entered wrong, two devices on unsynchronised crystals: tens of ppm) puts each
    sample ``e t`` late, so every angle drifts by ``e`` times the crank angle turned since the start
    (50 ppm: 14 deg after 32 s at 1500 rpm, net IMEP 35 % off at the end), while Pmax stays right.
    The drift over the crank angle between the two samples gives ``e``, divided by ``tdc_speed_ratio``
    (:meth:`PressureSample.tdc_speed_ratio`: the drift is measured at TDC, where the crank turns slower
    than on average). ``first``, ``last``: :func:`fired_check` of ``first_blocks``, ``last_blocks``, when the
    caller has them already;
    ``applied_ppm``: the clock the samples were placed by already (``--adc-clock-ppm``), which the
    warning adds to what it finds.
    """
    from .adc import adc_clock_problem

    if not first_blocks or not last_blocks or last_blocks[0].theta0_deg <= first_blocks[-1].theta0_deg:
        return None
    a = first if first is not None else fired_check(geom, first_blocks, cylinders)
    if a is None or a.usable() is not None:
        return None
    b = last if last is not None else fired_check(geom, last_blocks, cylinders)
    shift_deg = 0.0
    if b is None or b.usable() is not None:
        # drifted beyond the fit's search range (hundreds of ppm): look again where the peaks have moved to
        pa, pb = _peak_after_tdc_deg(geom, first_blocks, cylinders), _peak_after_tdc_deg(geom, last_blocks, cylinders)
        if pa is None or pb is None or not abs(pb - pa) > PEAK_SHIFT_REFIT_DEG:
            return None
        step = last_blocks[0].step_deg
        shift_deg = step * round((pb - pa) / step)
        b = fired_check(geom, [replace(x, theta0_deg=x.theta0_deg - shift_deg) for x in last_blocks], cylinders)
        if b is None or b.usable() is not None:
            return None
    drift_deg = b.offset_deg - shift_deg - a.offset_deg
    se_deg = math.hypot(_median_se_deg(a), _median_se_deg(b))
    if not (abs(drift_deg) > CLOCK_DRIFT_MIN_DEG and abs(drift_deg) > CLOCK_DRIFT_SIGMAS * se_deg):
        return None
    turned_deg = (float(np.mean([x.theta0_deg for x in last_blocks]))
                  - float(np.mean([x.theta0_deg for x in first_blocks])))
    # a later TDC estimate (offset down) means the samples sit later on the crank than they were taken
    ppm = applied_ppm - 1e6 * drift_deg / turned_deg / (tdc_speed_ratio if tdc_speed_ratio > 0 else 1.0)
    rate = (f" ({sample_rate_hz * (1 + 1e-6 * ppm):.8g} S/s for the stated {sample_rate_hz:.8g})"
            if sample_rate_hz else "")
    done = f" (with --adc-clock-ppm {applied_ppm:+g} applied)" if applied_ppm else ""
    return (f"the pressure drifts against the crank{done}: its fired-cycle TDC moves {-drift_deg:+.2f} deg (standard "
            f"error {se_deg:.2f}) from the first engine cycles to the last, {turned_deg / CYCLE_DEG:.0f} cycles "
            f"later, as if the ADC's clock ran {abs(ppm):.0f} ppm {'fast' if ppm > 0 else 'slow'} against the "
            f"counters'{rate}: every angle, net IMEP and MFB drift with it, Pmax does not; check {fix}"
            + (f", or process it again with `--adc-clock-ppm {ppm:+.0f}`" if adc_clock_problem(ppm) is None else ""))


#: The pressure channels' peaks, relative to each other, may lie this far from where the stated firing
#: TDCs put them before the channel order is warned about, deg. Set before looking at data: cylinders
#: differ in combustion phasing by a few degrees, a misfiring one peaks at TDC instead of 5-25 deg after
#: it; the next firing TDC of another cylinder lies 720 / n deg away (90 on an eight-cylinder).
CHANNEL_ORDER_TOLERANCE_DEG = 40.0
#: A channel's peak counts when it rises this far above the median of its cycle (bar) and lies within
#: CHANNEL_PEAK_SPREAD_DEG of the same angle in every cycle of the sample: a dead or noisy channel
#: has no peak to place.
CHANNEL_PEAK_RISE_BAR = 2.0
CHANNEL_PEAK_SPREAD_DEG = 20.0


def _wrap_360(x: float | np.ndarray) -> float | np.ndarray:
    """``x`` wrapped into (-360, 360] deg (the engine cycle)."""
    return CYCLE_DEG / 2 - np.mod(CYCLE_DEG / 2 - x, CYCLE_DEG)


def channel_order_warning(blocks: Sequence[CylinderPressure], firing_tdc_deg: Sequence[float],
                          cylinders: Sequence[int] | None, names: Sequence[str] | None = None) -> str | None:
    """A warning when the pressure channels of ``blocks`` do not peak in the order the stated firing
    TDCs give their cylinders, else None.

    Each channel's peak is placed in every engine cycle of ``blocks`` (the first ones the chain kept)
    and taken relative to the first channel's; the stated firing TDCs (``firing_tdc_deg`` of the
    engine's cylinders, ``cylinders`` the cylinder of each column) give where they should lie. Combustion
    phasing is about the same in every cylinder, so a channel further than
    :data:`CHANNEL_ORDER_TOLERANCE_DEG` from its place is on another cylinder than its name says
    (swapped at the amplifier), or the firing order is wrong; either way every per-cylinder figure is,
    and the TDC offset estimated from such cycles too. Channels without a clear peak are left out;
    fewer than two left: None.
    """
    cont = _continuous_pressure(blocks)
    if cont is None:
        return None
    return channel_order_problem(*cont, firing_tdc_deg, cylinders, names)


def channel_order_problem(first: int, step: float, p: np.ndarray, firing_tdc_deg: Sequence[float],
                          cylinders: Sequence[int] | None, names: Sequence[str] | None = None) -> str | None:
    """:func:`channel_order_warning` of a continuous record (``first`` index, ``step`` deg, ``p`` bar of
    shape (n, columns), NaN in its gaps: :func:`_continuous_pressure`)."""
    n, n_col = p.shape
    cyls = list(cylinders or range(1, n_col + 1))
    names = list(names or [f"p_cyl{c}" for c in cyls])
    per = int(round(CYCLE_DEG / step))
    peaks: dict[int, float] = {}
    for col in range(n_col):
        at: list[float] = []
        for k0 in range(0, n - per + 1, per):
            seg = p[k0:k0 + per, col]
            if not np.all(np.isfinite(seg)) or not seg.max() - np.median(seg) > CHANNEL_PEAK_RISE_BAR:
                continue
            at.append(float(step * (first + k0 + int(np.argmax(seg)))))
        if not at:
            continue
        rel = np.asarray(_wrap_360(np.asarray(at) - at[0])) + at[0]
        if rel.max() - rel.min() <= CHANNEL_PEAK_SPREAD_DEG:
            peaks[col] = float(np.median(rel))
    if len(peaks) < 2:
        return None
    ref = min(peaks)
    seen = {col: float(_wrap_360(peaks[col] - peaks[ref])) for col in sorted(peaks)}
    stated = {col: float(_wrap_360(firing_tdc_deg[cyls[col] - 1] - firing_tdc_deg[cyls[ref] - 1])) for col in seen}
    off = [col for col in seen if abs(float(_wrap_360(seen[col] - stated[col]))) > CHANNEL_ORDER_TOLERANCE_DEG]
    if not off:
        return None
    base = firing_tdc_deg[cyls[ref] - 1]
    implied = [float(np.mod(base + seen[col], CYCLE_DEG)) for col in seen]
    even = CYCLE_DEG / len(firing_tdc_deg)
    if all(abs(v / even - round(v / even)) * even <= 15.0 for v in implied):
        implied = [float(np.mod(round(v / even) * even, CYCLE_DEG)) for v in implied]
        order = "[" + ", ".join(f"{v:g}" for v in implied) + "]"
    else:
        order = "about [" + ", ".join(f"{v:.0f}" for v in implied) + "]"
    listed = ", ".join(f"{names[col]} {np.mod(seen[col], CYCLE_DEG):.0f} deg after it (stated "
                       f"{np.mod(stated[col], CYCLE_DEG):.0f})" for col in seen if col != ref)
    whose = "cylinders " + ", ".join(str(cyls[col]) for col in seen)
    return (f"the pressure channels do not peak in the stated firing order: after {names[ref]}'s peak, {listed}; "
            f"either the channels are not on the cylinders their names say (swapped "
            f"at the amplifier?) or the firing order is wrong (firing_tdc_deg of {whose} = {order} matches the "
            "pressures): every per-cylinder figure is wrong until one is fixed, and no TDC offset can be measured "
            "from these cycles")
