"""Per-cycle combustion figures and per-test-point statistics.

From a pegged :class:`~crankpress.process.cycles.CylinderCycle` (fine grid):

* ``pmax_bar``, ``theta_pmax_deg``: the highest sample between -90 and +120 deg, refined
  by the vertex of a least-squares quartic through the samples within
  ``pmax_fit_half_width_deg`` (8 deg) of it. A 3-point parabola on the noisy 0.1 deg data
  scatters by ~0.8 deg; a least-squares parabola needs a window so wide (+-4 deg) to
  average the noise that the skewed peak biases it (+0.05 deg); the quartic over +-8 deg
  follows the skew (measured: max |error| 0.05 deg, 1000 rpm 10 Nm, see the docs). On a
  peak too sharp for that window (a diesel-like rise of 7 bar/deg and more, where the
  quartic overshoots the samples by 1-3 %) a fit above the samples stands only where it
  describes its window and stays within what the samples and the noise allow; else the
  window is narrowed (:func:`_pmax_into`). The noise is what the same fit leaves elsewhere
  in the search window (:func:`_noise_var`), counted on the ADC samples where the grid is
  interpolated between coarser ones (``sample_step_deg``). ``pmax_sample_bar`` is the
  highest sample itself.
  :func:`peak_bar` is the same rule for any rows, the evaluation's for reconstructions;
* ``imep_net_bar`` (full -360..360 deg), ``imep_gross_bar`` (compression + expansion,
  -180..180 deg), ``pmep_bar = gross - net`` (positive = pumping loss): trapezoidal
  ``sum p dV / V_s`` on the fine grid, the same rule as the simulator's truth;
* ``mfb10/50/90_deg`` and ``heat_net_j`` from the single-zone apparent heat release
  ``dQ = n/(n-1) p dV + 1/(n-1) V dp`` (trapezoidal, ``polytropic_n``) over ``hr_window_deg``.

One numba pass computes them all (:func:`cycle_metrics_array`, :func:`grid_metrics`); the
readable NumPy definitions they are tested against live in the tests
(``tests/helpers/oracles_process.py``).
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from dataclasses import dataclass, fields
from typing import TYPE_CHECKING

import numba
import numpy as np

from ..engine import EngineGeometry
from ..recording.blocks import CombustionClass, CycleMetrics

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

    from .cycle_store import CylinderCycle

__all__ = ["MetricsConfig", "FigureStatistics", "figure_statistics", "FIGURES", "COMBUSTION_FIELDS", "N_FIGURES",
           "combustion_classes", "cycle_metrics_array", "grid_metrics", "nanmean", "peak_bar"]


def nanmean(a: np.ndarray, axis: int | None = None) -> np.ndarray | float:
    """``np.nanmean`` without its RuntimeWarning: a slice of only NaN (a cycle or cylinder
    without the figure, an expected case) averages to NaN silently."""
    a = np.asarray(a, dtype=np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.nansum(a, axis=axis) / np.sum(~np.isnan(a), axis=axis)


@dataclass(frozen=True)
class FigureStatistics:
    """The statistics of one figure over the cycles of a recording (:func:`figure_statistics`).

    ``mean``, ``std`` (population, the figure's unit), ``cov_pct = 100 std / mean`` and
    ``lnv_pct = 100 min / mean`` (lowest normalised value); ``n`` finite values. COV and LNV are
    NaN for a crank-angle position (its origin is arbitrary: ``theta_*``, ``mfb*``) and where the
    mean is not > 0."""

    mean: float
    std: float
    cov_pct: float
    lnv_pct: float
    n: int


def figure_statistics(name: str, values: ArrayLike) -> FigureStatistics:
    """COV, LNV, mean and standard deviation of figure ``name`` over ``values`` (NaN left out): the
    one rule for every figure, for ``crankpress process`` / ``info`` and the dataset API."""
    v = np.asarray(values, dtype=np.float64).ravel()
    v = v[np.isfinite(v)]
    if not v.size:
        return FigureStatistics(np.nan, np.nan, np.nan, np.nan, 0)
    mean, std = float(v.mean()), float(v.std())
    relative = mean > 0.0 and not name.startswith(("theta_", "mfb"))
    return FigureStatistics(mean, std, 100.0 * std / mean if relative else np.nan,
                            100.0 * float(v.min()) / mean if relative else np.nan, int(v.size))


@dataclass(frozen=True)
class MetricsConfig:
    """Settings of the per-cycle figures (angles local to the firing TDC, deg)."""

    pmax_search_deg: tuple = (-90.0, 120.0)
    pmax_fit_half_width_deg: float = 8.0
    pmax_fit_degree: int = 4
    polytropic_n: float = 1.30
    hr_window_deg: tuple = (-60.0, 110.0)
    #: the pressure rise rate: a least-squares line over +-``dpdtheta_half_width_deg`` at every point of the search
    dpdtheta_search_deg: tuple = (-60.0, 90.0)
    dpdtheta_half_width_deg: float = 1.0
    #: the polytropic indices: log p on log V over these windows (after IVC / before combustion; after it / before EVO)
    compression_fit_deg: tuple = (-90.0, -40.0)
    expansion_fit_deg: tuple = (70.0, 120.0)
    #: the start of combustion (MFB0) as this fraction of the net heat released
    combustion_start_fraction: float = 0.05
    #: Woschni's wall heat (gross heat release): charge temperature at IVC, walls, the correlation's constants
    ivc_deg: float = -140.0
    ivc_temperature_k: float = 325.0
    wall_temperature_k: float = 450.0
    woschni_c1: float = 2.28
    woschni_c2_m_s_k: float = 3.24e-3
    wall_heat_step_deg: float = 1.0
    #: the combustion class (:func:`combustion_classes`): the heat ratio (net heat release over ``p V`` at IVC)
    #: against the median of the cylinder's last ``combustion_reference_cycles`` fired cycles
    misfire_heat_ratio: float = 0.5
    misfire_share: float = 0.1
    partial_burn_share: float = 0.8
    combustion_reference_cycles: int = 16


#: The figures the kernels compute, in the order of their output columns: the figure
#: fields of the recorded :class:`~crankpress.recording.blocks.CycleMetrics` (declared
#: there, once), then the heat ratio (net heat release over ``p V`` at IVC, the combustion class's
#: input, :func:`combustion_classes`), which the block leaves out (its
#: ``flags`` and ``saturation_fraction`` are checks, not figures: :mod:`.flags`, :mod:`.saturation`;
#: the ``*_band_*`` fields are a prediction's error bar, :mod:`crankpress.model.uncertainty`; ``peg_*`` the
#: pegging's, :mod:`.pegging`; the ``knock_*`` fields are :mod:`.knock`'s kernel's).
FIGURES = tuple(f.name for f in fields(CycleMetrics)
                if f.name not in ("cycle", "cylinder", "firing_tdc_deg", "time_s", "source", "flags",
                                  "saturation_fraction", "pmax_band_bar", "theta_pmax_band_deg",
                                  "imep_net_band_bar", "peg_offset_bar", "peg_departure_bar")
                and not f.name.startswith("knock_")) + ("heat_ratio",)
#: The combustion figures (float fields of CycleMetrics the kernel computes besides Pmax, IMEP and MFB;
#: its ``combustion`` class is :func:`combustion_classes`), as the pipeline copies them into the block.
COMBUSTION_FIELDS = ("heat_net_j", "heat_gross_j", "n_compression", "n_expansion", "dpdtheta_max_bar_deg",
                     "theta_dpdtheta_max_deg", "mfb05_deg", "burn_0_10_deg", "burn_10_90_deg")
#: The number of :data:`FIGURES`, the kernels' output columns.
N_FIGURES = len(FIGURES)



@functools.lru_cache(maxsize=16)
def _volume_table(geometry: EngineGeometry, theta0_deg: float, step_deg: float, n: int) -> np.ndarray:
    """Cylinder volume (m^3) on a local grid; every cycle shares the same grid."""
    return geometry.cylinder_volume_m3(theta0_deg + step_deg * np.arange(n))


@numba.njit(cache=True, nogil=True)
def _solve_small(a, b):
    """``a x = b`` for a small dense system by Gaussian elimination with partial pivoting
    (``a``, ``b`` are overwritten); a LAPACK call costs more than the arithmetic here."""
    m = b.shape[0]
    for col in range(m):
        piv = col
        for r in range(col + 1, m):
            if abs(a[r, col]) > abs(a[piv, col]):
                piv = r
        if piv != col:
            for c in range(m):
                a[col, c], a[piv, c] = a[piv, c], a[col, c]
            b[col], b[piv] = b[piv], b[col]
        for r in range(col + 1, m):
            f = a[r, col] / a[col, col]
            for c in range(col, m):
                a[r, c] -= f * a[col, c]
            b[r] -= f * b[col]
    x = np.empty(m)
    for r in range(m - 1, -1, -1):
        acc = b[r]
        for c in range(r + 1, m):
            acc -= a[r, c] * x[c]
        x[r] = acc / a[r, r]
    return x


@numba.njit(cache=True, nogil=True)
def _poly_fit(x, y, degree):
    """Coefficients (ascending powers) of the least-squares polynomial through (x, y), |x| <= 1."""
    m = degree + 1
    # normal equations from the power sums: a[r, c] = sum x^(r+c), b[r] = sum x^r y
    sx = np.zeros(2 * m - 1)
    b = np.zeros(m)
    for i in range(x.shape[0]):
        xi, yi = x[i], y[i]
        pw = 1.0
        for k in range(2 * m - 1):
            sx[k] += pw
            if k < m:
                b[k] += pw * yi
            pw *= xi
    a = np.empty((m, m))
    for r in range(m):
        for c in range(m):
            a[r, c] = sx[r + c]
    return _solve_small(a, b)


@numba.njit(cache=True, nogil=True)
def _poly_rss(x, y, coef):
    """Residual sum of squares of ``y`` about the polynomial ``coef`` (ascending powers) at ``x``."""
    m = coef.shape[0]
    rss = 0.0
    for i in range(x.shape[0]):
        r = 0.0
        for k in range(m - 1, -1, -1):
            r = r * x[i] + coef[k]
        rss += (y[i] - r) ** 2
    return rss


@numba.njit(cache=True, nogil=True)
def _poly_max(x, y, degree):
    """Least-squares polynomial through (x, y), |x| <= 1: (value, u) of its maximum in [-1, 1]
    nearest a stationary point (grid search at 0.01, then Newton on the derivative), and the
    residual sum of squares."""
    m = degree + 1
    coef = _poly_fit(x, y, degree)
    # coarse search (step 0.01), then Newton: the nearest stationary point of the maximum
    n_grid = 201
    vals = np.empty(n_grid)
    for j in range(n_grid):
        u = (j - 100) / 100.0
        v = 0.0
        for k in range(m - 1, -1, -1):
            v = v * u + coef[k]
        vals[j] = v
    best_j, best_v = 100, -np.inf
    for j in range(n_grid):
        if vals[j] > best_v:
            best_j, best_v = j, vals[j]
    u = (best_j - 100) / 100.0
    for _ in range(12):  # Newton on p'(u) = 0
        d1, d2 = 0.0, 0.0
        for k in range(m - 1, 0, -1):
            d1 = d1 * u + k * coef[k]
        for k in range(m - 1, 1, -1):
            d2 = d2 * u + k * (k - 1) * coef[k]
        if d2 >= 0.0:
            break
        u_new = u - d1 / d2
        if abs(u_new) > 1.0:
            break
        u = u_new
    v = 0.0
    for k in range(m - 1, -1, -1):
        v = v * u + coef[k]
    return v, u, _poly_rss(x, y, coef)


def trapezoid_weights(vol: np.ndarray, i0: int, i1: int) -> np.ndarray:
    """Weights ``w`` with ``sum_j p_j w_j`` = the trapezoidal ``sum p dV`` over points
    ``i0 .. i1 - 1`` (zero elsewhere): ``w_j = (V_{j+1} - V_{j-1}) / 2`` inside, half
    steps at the ends."""
    w = np.zeros(vol.shape[0])
    if i1 - i0 >= 2:
        dv = np.diff(vol[i0:i1])
        w[i0:i1 - 1] += 0.5 * dv
        w[i0 + 1:i1] += 0.5 * dv
    return w


@numba.njit(cache=True, nogil=True)
def _dot4(x, w, i0, i1):
    """``sum_{i0 <= j < i1} x_j w_j`` in four interleaved partial sums (unsigned indices)."""
    s0 = s1 = s2 = s3 = 0.0
    n4 = i0 + (i1 - i0) // 4 * 4
    for j in range(np.uint64(i0), np.uint64(n4), np.uint64(4)):
        s0 += x[j] * w[j]
        s1 += x[j + np.uint64(1)] * w[j + np.uint64(1)]
        s2 += x[j + np.uint64(2)] * w[j + np.uint64(2)]
        s3 += x[j + np.uint64(3)] * w[j + np.uint64(3)]
    for j in range(n4, i1):
        s0 += x[j] * w[j]
    return (s0 + s1) + (s2 + s3)


@numba.njit(cache=True, nogil=True)
def _dot4_pair(x, y, w, i0, i1):
    """:func:`_dot4` of ``x`` and of ``y`` with the same ``w`` at once (eight independent
    partial sums instead of four: the loop is bound by the additions' latency)."""
    s0 = s1 = s2 = s3 = 0.0
    t0 = t1 = t2 = t3 = 0.0
    n4 = i0 + (i1 - i0) // 4 * 4
    for j in range(np.uint64(i0), np.uint64(n4), np.uint64(4)):
        j1, j2, j3 = j + np.uint64(1), j + np.uint64(2), j + np.uint64(3)
        s0 += x[j] * w[j]
        t0 += y[j] * w[j]
        s1 += x[j1] * w[j1]
        t1 += y[j1] * w[j1]
        s2 += x[j2] * w[j2]
        t2 += y[j2] * w[j2]
        s3 += x[j3] * w[j3]
        t3 += y[j3] * w[j3]
    for j in range(n4, i1):
        s0 += x[j] * w[j]
        t0 += y[j] * w[j]
    return (s0 + s1) + (s2 + s3), (t0 + t1) + (t2 + t3)


#: A refined Pmax may lie above what the samples allow (:func:`_sampling_bound`) by this many
#: noise standard deviations, and a fit above the 3-point vertex must leave residuals within
#: this many standard errors of the noise variance.
PMAX_NOISE_ALLOWANCE = 3.0
#: The residual RMS a fit may leave on a noiseless trace, relative to the highest sample
#: (1e-4: 0.01 %, a twentieth of the 0.2 % the refinement is held to).
PMAX_FIT_FLOOR_REL = 1.0e-4


@numba.njit(cache=True, nogil=True)
def _fit_peak(theta0, step, p_bar, i, h, half_width, degree):
    """:func:`_poly_max` over samples ``i - h .. i + h`` (clipped to the row), scaled by ``half_width``:
    (value, u, residual variance per degree of freedom, number of samples)."""
    n = p_bar.shape[0]
    lo, hi = max(i - h, 0), min(i + h + 1, n)
    x = (theta0 + step * np.arange(lo, hi) - (theta0 + step * i)) / half_width
    v, u, rss = _poly_max(x, p_bar[lo:hi], degree)
    return v, u, rss / max(hi - lo - degree - 1, 1), hi - lo


@numba.njit(cache=True, nogil=True)
def _parabola_peak(p_bar, i):
    """Vertex of the parabola through samples ``i - 1, i, i + 1``: (value, offset in samples, |offset| <= 0.5);
    the sample itself at a row's end or where the three do not make a maximum."""
    n = p_bar.shape[0]
    y0 = p_bar[i]
    if i < 1 or i > n - 2:
        return y0, 0.0
    ym, yp = p_bar[i - 1], p_bar[i + 1]
    den = ym - 2.0 * y0 + yp
    if not den < 0.0:
        return y0, 0.0
    delta = min(max(0.5 * (ym - yp) / den, -0.5), 0.5)
    return y0 - 0.25 * (ym - yp) * delta, delta


@numba.njit(cache=True, nogil=True)
def _sampling_bound(p_bar, i):
    """The highest value a concave peak through samples ``i - 2 .. i + 2`` can reach between
    ``i - 1`` and ``i + 1``: on each interval, the crossing of the secants of the two
    neighbouring intervals, extended over it (a concave curve lies below them there)."""
    n = p_bar.shape[0]
    best = p_bar[i]
    for a in range(i - 1, i + 1):
        b = a + 1
        if a < 1 or b > n - 2:
            continue
        s1 = p_bar[a] - p_bar[a - 1]  # per sample, extended forward from a
        s2 = p_bar[b + 1] - p_bar[b]  # extended backward from b
        if not s1 - s2 > 0.0:
            continue
        x = min(max((p_bar[b] - p_bar[a] + s1 * a - s2 * b) / (s1 - s2), a), b)
        best = max(best, min(p_bar[a] + s1 * (x - a), p_bar[b] + s2 * (x - b)))
    return best


@numba.njit(cache=True, nogil=True)
def _orthonormal_powers(length, degree):
    """Rows ``0 .. degree``: an orthonormal basis of the polynomials of that degree on ``length``
    equally spaced points in [-1, 1] (Gram-Schmidt of the powers, twice)."""
    half = 0.5 * (length - 1)
    x = (np.arange(length) - half) / half
    q = np.empty((degree + 1, length))
    for k in range(degree + 1):  # (dot products written out: numba's np.dot imports scipy.linalg for BLAS)
        w = x ** k
        for _ in range(2):
            for r in range(k):
                d = 0.0
                for j in range(length):
                    d += q[r, j] * w[j]
                w = w - d * q[r]
        d = 0.0
        for j in range(length):
            d += w[j] * w[j]
        q[k] = w / np.sqrt(d)
    return q


@numba.njit(cache=True, nogil=True)
def _noise_var(p_bar, lo, hi, h, degree, corr):
    """Noise variance of samples ``lo .. hi - 1``: the median residual variance of the peak's own
    fit (degree ``degree`` over ``2 h + 1`` samples) on consecutive blocks tiling them, where the
    trace is smooth and the fit leaves the noise (the peak is a small part of them). On the
    samples as they are, the noise of an interpolation between coarser samples included, so that
    it is what the fit at the peak leaves. ``corr`` (>= 1): grid steps per independent sample, the
    median's bias ``(1 - 2 / 9k)^3`` on ``k = dof / corr`` is divided out. Blocks with a NaN are
    left out; 0 when fewer than three blocks of ``degree + 3`` samples fit."""
    length = 2 * h + 1
    nb = (hi - lo) // length
    if nb < 3:
        length, nb = (hi - lo) // 3, 3
        if length < degree + 3:
            return 0.0
    q = _orthonormal_powers(length, degree)
    m = degree + 1
    dof = length - degree - 1
    s0 = lo + ((hi - lo) - nb * length) // 2  # the blocks centred in the window
    v = np.empty(nb)
    c = np.empty(m)
    n_ok = 0
    for b in range(nb):
        j0 = s0 + b * length
        y0 = p_bar[j0 + length // 2]  # (the residual is the same about any level; less cancellation)
        ss = 0.0
        c[:] = 0.0
        for j in range(length):  # residual = |y|^2 - the squares of its projections
            y = p_bar[j0 + j] - y0
            ss += y * y
            for r in range(m):
                c[r] += q[r, j] * y
        if not ss == ss:  # a NaN in the block
            continue
        for r in range(m):
            ss -= c[r] * c[r]
        v[n_ok] = max(ss, 0.0) / dof
        n_ok += 1
    if n_ok == 0:
        return 0.0
    k = max(dof / corr, 1.0)
    return np.median(v[:n_ok]) / (1.0 - 2.0 / (9.0 * k)) ** 3


@numba.njit(cache=True, nogil=True)
def _pmax_into(theta0, step, p_bar, search_lo, search_hi, half_width, degree, spacing, out):
    """``out[0:2]`` <- Pmax and its angle: the first maximum in the search window, refined
    by :func:`_poly_max` over ``half_width`` either side; returns the highest sample.

    A fit at or below the 3-point parabola's vertex through the highest sample stands. A fit
    above it stands only where it describes its window (residual variance within
    :data:`PMAX_NOISE_ALLOWANCE` standard errors of the noise variance, or below
    :data:`PMAX_FIT_FLOOR_REL`) and stays below what the samples allow (:func:`_sampling_bound`)
    plus :data:`PMAX_NOISE_ALLOWANCE` noise sigmas; the noise is that the same fit leaves over
    the search window (:func:`_noise_var`). ``spacing``: the samples' spacing in grid steps;
    a grid interpolated between coarser samples (``spacing`` > 1) has ``spacing`` times fewer
    independent values, and the standard errors count those. Otherwise the window is halved,
    down to five samples, and the parabola's vertex is taken when no window stands, or when a
    window holds no more samples than ``degree`` (a grid coarser than ``half_width / 2``, e.g.
    6 deg, or the row's end). On a smooth peak the first fit stands."""
    n = p_bar.shape[0]
    ia = max(int(np.ceil((search_lo - theta0) / step - 1e-6)), 0)
    ib = min(int(np.ceil((search_hi - theta0) / step - 1e-6)), n)
    k = ia
    while k < ib - 1 and p_bar[k] != p_bar[k]:  # NaN samples never win: start at the first number
        k += 1
    best = np.uint64(k)
    best_v = p_bar[best]
    for j in range(np.uint64(k), np.uint64(ib)):  # the first maximum (the best value kept in a register)
        v = p_bar[j]
        if v > best_v:
            best, best_v = j, v
    i = int(best)
    h = max(1, int(np.round(half_width / step)))
    width = half_width
    vertex, delta = _parabola_peak(p_bar, i)
    if min(i + h + 1, n) - max(i - h, 0) <= degree:  # too few samples for the fit (a grid coarser than
        out[0] = vertex                               # half_width / 2, or the row's end): the vertex
        out[1] = theta0 + step * (i + delta)
        return best_v
    pmax, u, var, m = _fit_peak(theta0, step, p_bar, i, h, width, degree)
    if not pmax > vertex:  # at or below the parabola's vertex: the fit stands whatever the noise
        out[0] = pmax
        out[1] = theta0 + step * i + u * width
        return best_v
    corr = max(spacing, 1.0)
    noise_var = _noise_var(p_bar, k, ib, h, degree, corr)
    bound = max(vertex, _sampling_bound(p_bar, i)) + PMAX_NOISE_ALLOWANCE * np.sqrt(noise_var)
    floor = (PMAX_FIT_FLOOR_REL * best_v) ** 2
    h_min = max(2, (degree + 1) // 2)
    while True:
        dof = max((m - degree - 1) / corr, 1.0)
        if not pmax > vertex or (pmax <= bound and var <= noise_var * (
                1.0 + PMAX_NOISE_ALLOWANCE * np.sqrt(2.0 / dof)) + floor):
            out[0] = pmax
            out[1] = theta0 + step * i + u * width
            return best_v
        if h <= h_min or min(i + max(h // 2, h_min) + 1, n) - max(i - max(h // 2, h_min), 0) <= degree:
            break
        h = max(h // 2, h_min)
        width = step * h
        pmax, u, var, m = _fit_peak(theta0, step, p_bar, i, h, width, degree)
    out[0] = vertex
    out[1] = theta0 + step * (i + delta)
    return best_v


@numba.njit(cache=True, nogil=True)
def _peak_rows(theta0, step, p_rows, search_lo, search_hi, half_width, degree, spacing, out):
    """:func:`_pmax_into` of every row of ``p_rows`` (n_rows, n) into ``out`` (n_rows, 2)."""
    for r in range(p_rows.shape[0]):
        _pmax_into(theta0, step, p_rows[r], search_lo, search_hi, half_width, degree, spacing, out[r])


def peak_bar(theta0_deg: float, step_deg: float, p_rows: np.ndarray, config: MetricsConfig | None = None,
             sample_step_deg: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Pmax (bar) and its angle (deg) of pressure rows on one uniform local grid: the one
    Pmax rule, that of the per-cycle figures, for measured and reconstructed traces alike.

    Parameters
    ----------
    theta0_deg, step_deg : float
        The grid ``theta0_deg + step_deg k`` (deg, local to the firing TDC).
    p_rows : ndarray, shape (..., n)
        Pressure, bar.
    config : MetricsConfig, optional
        Search window, fit half width and degree.
    sample_step_deg : float, optional
        Spacing of the samples the rows were interpolated from, deg (None: the rows are the
        samples, or finer); see :func:`cycle_metrics_array`.

    Returns
    -------
    pmax_bar, theta_pmax_deg : ndarray, shape ``p_rows.shape[:-1]``
    """
    cfg = config if config is not None else MetricsConfig()
    p = np.asarray(p_rows, dtype=np.float64)
    rows = np.ascontiguousarray(p.reshape(-1, p.shape[-1]))
    out = np.empty((rows.shape[0], 2))
    if rows.shape[0]:
        _peak_rows(float(theta0_deg), float(step_deg), rows, float(cfg.pmax_search_deg[0]),
                   float(cfg.pmax_search_deg[1]), float(cfg.pmax_fit_half_width_deg), int(cfg.pmax_fit_degree),
                   _spacing(sample_step_deg, step_deg), out)
    return out[:, 0].reshape(p.shape[:-1]), out[:, 1].reshape(p.shape[:-1])


@numba.njit(cache=True, nogil=True)
def _imep_into(net, gross, v_swept, out):
    """``out[2:5]`` <- net and gross IMEP and PMEP from the ``sum p dV`` (J per bar)."""
    out[2] = net / v_swept
    out[3] = gross / v_swept
    out[4] = (gross - net) / v_swept


@numba.njit(cache=True, nogil=True)
def _heat_increments(p_bar, vol, i_hr0, i_hr1, n_poly, q):
    """``q[j]`` <- the apparent heat released between points ``i_hr0 + j - 1`` and ``i_hr0 + j``
    (``q[0] = 0``), J; their running sum is the heat release."""
    m = i_hr1 - i_hr0
    inv = 1.0 / (n_poly - 1.0)
    pw, vw = p_bar[i_hr0:i_hr1], vol[i_hr0:i_hr1]
    q[0] = 0.0
    for j in range(np.uint64(1), np.uint64(m)):  # (vectorised)
        a = j - np.uint64(1)
        pm = 0.5 * (pw[a] + pw[j]) * 1.0e5
        vm = 0.5 * (vw[a] + vw[j])
        q[j] = (n_poly * pm * (vw[j] - vw[a]) + vm * (pw[j] - pw[a]) * 1.0e5) * inv


@numba.njit(cache=True, nogil=True)
def _mfb_into(theta0, step, i_hr0, q, out):
    """``out[5:8]`` <- MFB10/50/90 (deg, linear between the points around each first
    crossing; NaN without heat released) and ``out[9]`` <- the total heat from the running sum ``q``."""
    m = q.shape[0]
    total = q[m - 1]
    out[9] = total
    fractions = (0.1, 0.5, 0.9)
    j_start = 1  # the fractions ascend: each first crossing is at or after the previous one
    for f in range(3):
        out[5 + f] = np.nan
        if not total > 0:
            continue
        target = fractions[f]
        # below ``q_floor`` q / total < target for certain (the margin is far above rounding),
        # so the division is only evaluated near the crossing
        q_floor = target * total * (1.0 - 1e-12)
        for j in range(j_start, m):
            if q[j] >= q_floor and q[j] / total >= target:
                x0, x1 = q[j - 1] / total, q[j] / total
                out[5 + f] = theta0 + step * (i_hr0 + j - 1) + (target - x0) / (x1 - x0) * step
                j_start = j
                break


#: Output columns of the combustion figures (:func:`_combustion_into`); the net heat release is the
#: column :func:`_mfb_into` writes its total to.
_K_HEAT_NET, _K_HEAT_GROSS = FIGURES.index("heat_net_j"), FIGURES.index("heat_gross_j")
_K_N_COMP, _K_N_EXP = FIGURES.index("n_compression"), FIGURES.index("n_expansion")
_K_DPDT, _K_THETA_DPDT = FIGURES.index("dpdtheta_max_bar_deg"), FIGURES.index("theta_dpdtheta_max_deg")
_K_MFB10, _K_MFB90, _K_MFB05 = FIGURES.index("mfb10_deg"), FIGURES.index("mfb90_deg"), FIGURES.index("mfb05_deg")
_K_BURN_0_10, _K_BURN_10_90 = FIGURES.index("burn_0_10_deg"), FIGURES.index("burn_10_90_deg")
_K_CLASS, _K_RATIO = FIGURES.index("combustion"), FIGURES.index("heat_ratio")
assert _K_HEAT_NET == 9, "_mfb_into writes the heat total to column 9"


@numba.njit(cache=True, nogil=True)
def _polytropic_fit(p_bar, lnv, i0, i1):
    """``(n, ln C)`` of ``p V^n = C`` (p in bar) by least squares of ``ln p`` on ``ln V`` over points
    ``i0 .. i1 - 1``; NaN with fewer than three points or a pressure not > 0."""
    m = i1 - i0
    if m < 3 or i0 < 0:
        return np.nan, np.nan
    xm = 0.0
    for j in range(i0, i1):
        xm += lnv[j]
    xm /= m
    sy = sxy = sxx = 0.0
    for j in range(i0, i1):
        pj = p_bar[j]
        if not pj > 0.0:
            return np.nan, np.nan
        x, y = lnv[j] - xm, np.log(pj)
        sy += y
        sxy += x * y
        sxx += x * x
    n = -sxy / sxx
    return n, sy / m + n * xm


@numba.njit(cache=True, nogil=True)
def _dpdtheta_into(theta0, step, p_bar, i0, i1, h, out):
    """``out[_K_DPDT]``, ``out[_K_THETA_DPDT]`` <- the largest pressure rise rate (bar/deg) and its angle: at
    every point of ``i0 .. i1 - 1`` the slope of the least-squares line through the ``2 h + 1`` points
    centred on it, the highest refined by the parabola through it and its neighbours."""
    n = p_bar.shape[0]
    i0, i1 = max(i0, h), min(i1, n - h)
    out[_K_DPDT] = out[_K_THETA_DPDT] = np.nan
    if i1 - i0 < 3:
        return
    ssq = 0.0
    for k in range(1, h + 1):
        ssq += k * k
    scale = 1.0 / (2.0 * ssq * step)
    d = np.empty(i1 - i0)
    # s1 = sum_k k p[i + k] and w = sum_k p[i + k] over k = -h .. h, carried from one point to the next
    s1 = w = 0.0
    for k in range(-h, h + 1):
        s1 += k * p_bar[i0 + k]
        w += p_bar[i0 + k]
    d[0] = s1 * scale
    for j in range(1, i1 - i0):
        i = i0 + j  # s1(i) = s1(i - 1) + h p[i - 1 - h] + (h + 1) p[i + h] - w(i)
        w += p_bar[i + h] - p_bar[i - 1 - h]
        s1 += h * p_bar[i - 1 - h] + (h + 1) * p_bar[i + h] - w
        d[j] = s1 * scale
    best, best_v = -1, -np.inf
    for j in range(d.shape[0]):
        if d[j] > best_v:
            best, best_v = j, d[j]
    if best < 0:
        return
    v, delta = _parabola_peak(d, best)
    out[_K_DPDT] = v
    out[_K_THETA_DPDT] = theta0 + step * (i0 + best + delta)


@numba.njit(cache=True, nogil=True)
def _fraction_deg(theta0, step, i_hr0, q, target):
    """The angle where the running heat sum ``q`` first reaches ``target`` of its total (the rule of
    :func:`_mfb_into`), deg; NaN without heat released."""
    m = q.shape[0]
    total = q[m - 1]
    if not total > 0:
        return np.nan
    q_floor = target * total * (1.0 - 1e-12)  # below it q / total < target for certain (as _mfb_into)
    for j in range(1, m):
        if q[j] >= q_floor and q[j] / total >= target:
            x0, x1 = q[j - 1] / total, q[j] / total
            return theta0 + step * (i_hr0 + j - 1) + (target - x0) / (x1 - x0) * step
    return np.nan


@numba.njit(cache=True, nogil=True)
def _woschni_dq_j_deg(p_bar, v_m3, ln_v, k):
    """Woschni's wall heat flow out of the charge at one point, J per crank degree: ``h A (T - T_wall) / (6 N)``
    with ``h = 3.26 B^-0.2 p_kPa^0.8 T^-0.55 w^0.8`` (W/m^2 K), ``w = C1 S_p + C2 V_s T_ivc / (p V)_ivc
    (p - p_mot)``, ``p_mot = C / V^n``, ``T = T_ivc p V / (p V)_ivc``, ``A = pi B^2 / 2 + 4 V / B``; ``k``: the
    constants of the cycle (:func:`_wall_heat_j`)."""
    if not p_bar > 0.0:
        return np.nan
    ln_p = np.log(p_bar)
    t_k = k[0] * p_bar * v_m3
    w = k[1] + k[2] * max(p_bar - np.exp(k[3] - k[4] * ln_v), 0.0)
    # the powers by one exp: ln h = ln 3.26 - 0.2 ln B + 0.8 ln(100 p) - 0.55 ln T + 0.8 ln w
    h = np.exp(k[5] + 0.8 * ln_p - 0.55 * (k[6] + ln_p + ln_v) + 0.8 * np.log(w))
    return h * (k[7] + k[8] * v_m3) * (t_k - k[9]) * k[10]


@numba.njit(cache=True, nogil=True)
def _wall_heat_j(p_bar, vol, lnv, i0, i1, stride, step, n_c, ln_c, pv_ivc, speed_rpm, par):
    """The wall heat of points ``i0 .. i1 - 1``, J: :func:`_woschni_dq_j_deg` every ``stride`` points (and
    at the last), trapezoidal; the motored pressure is the compression's fit ``C / V^n`` and ``(p V)_ivc``
    its value at IVC (``par``: :func:`_combustion_par`). NaN without a speed or a compression fit."""
    if not (speed_rpm > 0.0 and pv_ivc > 0.0) or i1 - i0 < 2:
        return np.nan
    bore, stroke, t_ivc, t_wall, c1, c2, v_swept = par[0], par[1], par[2], par[3], par[4], par[5], par[6]
    k = np.array([t_ivc / pv_ivc, c1 * 2.0 * stroke * speed_rpm / 60.0, c2 * v_swept * t_ivc / pv_ivc, ln_c, n_c,
                  np.log(3.26) - 0.2 * np.log(bore) + 0.8 * np.log(100.0), np.log(t_ivc / pv_ivc),
                  0.5 * np.pi * bore * bore, 4.0 / bore, t_wall, 1.0 / (6.0 * speed_rpm)])
    total = 0.0
    j_prev = i0
    f_prev = _woschni_dq_j_deg(p_bar[i0], vol[i0], lnv[i0], k)
    j = i0
    while j < i1 - 1:
        j = min(j + stride, i1 - 1)
        f = _woschni_dq_j_deg(p_bar[j], vol[j], lnv[j], k)
        total += 0.5 * (f_prev + f) * step * (j - j_prev)
        j_prev, f_prev = j, f
    return total


@numba.njit(cache=True, nogil=True)
def _combustion_into(theta0, step, p_bar, vol, lnv, q, i_hr0, speed_rpm, cidx, cpar, out):
    """The combustion figures into ``out`` from the running net heat sum ``q`` (:func:`_mfb_into` has run):
    polytropic indices, max dp/dtheta, MFB05 and the burn durations, the gross heat release, the
    heat ratio and the misfire part of the combustion class (:func:`combustion_classes` completes it)."""
    n_c, ln_c = _polytropic_fit(p_bar, lnv, cidx[0], cidx[1])
    out[_K_N_COMP] = n_c
    out[_K_N_EXP] = _polytropic_fit(p_bar, lnv, cidx[2], cidx[3])[0]
    _dpdtheta_into(theta0, step, p_bar, cidx[4], cidx[5], cidx[6], out)
    mfb05 = _fraction_deg(theta0, step, i_hr0, q, cpar[10])
    out[_K_MFB05] = mfb05
    out[_K_BURN_0_10] = out[_K_MFB10] - mfb05
    out[_K_BURN_10_90] = out[_K_MFB90] - out[_K_MFB10]
    # the trapped charge from the compression's fit at IVC: p V there (bar m^3), T = T_ivc p V / (p V)_ivc
    pv_ivc = np.exp(ln_c + (1.0 - n_c) * cpar[8]) if n_c == n_c else np.nan
    heat = q[q.shape[0] - 1]
    ratio = heat / (pv_ivc * 1.0e5)
    out[_K_RATIO] = ratio
    out[_K_CLASS] = 0.0 if not ratio == ratio else (3.0 if ratio < cpar[9] else 1.0)
    out[_K_HEAT_GROSS] = heat + _wall_heat_j(p_bar, vol, lnv, i_hr0, i_hr0 + q.shape[0], cidx[7], step, n_c, ln_c,
                                             pv_ivc, speed_rpm, cpar)


@numba.njit(cache=True, nogil=True)
def _cycle_metrics_kernel(theta0, step, p_bar, spacing, speed_rpm, vol, w_net, w_gross, search_lo, search_hi,
                          half_width, degree, i_gross0, i_gross1, i_hr0, i_hr1, n_poly, v_swept, lnv, cidx, cpar, out):
    """All per-cycle figures of one cylinder cycle on a uniform local grid.

    ``out`` <- the columns of :data:`FIGURES`: pmax_bar, theta_pmax_deg, imep_net, imep_gross, pmep,
    mfb10, mfb50, mfb90, pmax_sample_bar, then the combustion figures (:func:`_combustion_into`). ``spacing``:
    that of :func:`_pmax_into`; ``speed_rpm``: the cycle's speed (NaN: not known, no gross heat release).
    """
    n = p_bar.shape[0]
    out[8] = _pmax_into(theta0, step, p_bar, search_lo, search_hi, half_width, degree, spacing, out)
    # trapezoids sum p dV as sum p_j w_j (trapezoid weights of the range, prepared once)
    net = _dot4(p_bar, w_net, 0, n)
    gross = _dot4(p_bar, w_gross, max(min(i_gross0, n - 1), 0), max(min(i_gross1, n), 0))
    _imep_into(net, gross, v_swept, out)
    q = np.empty(i_hr1 - i_hr0)
    _heat_increments(p_bar, vol, i_hr0, i_hr1, n_poly, q)
    for j in range(1, q.shape[0]):
        q[j] += q[j - 1]
    _mfb_into(theta0, step, i_hr0, q, out)
    _combustion_into(theta0, step, p_bar, vol, lnv, q, i_hr0, speed_rpm, cidx, cpar, out)


@numba.njit(cache=True, nogil=True)
def _cycle_metrics_pair(theta0, step, pa, pb, sa, sb, ra, rb, vol, w_net, w_gross, search_lo, search_hi, half_width,
                        degree, i_gross0, i_gross1, i_hr0, i_hr1, n_poly, v_swept, lnv, cidx, cpar, out_a, out_b,
                        qa, qb):
    """:func:`_cycle_metrics_kernel` of two cycles on the same grid, their latency-bound
    sums (IMEP, the running heat sum) side by side (``ra``, ``rb``: their speeds); ``qa``, ``qb`` are scratch of
    ``i_hr1 - i_hr0``. The same arithmetic per cycle: bit-identical."""
    n = pa.shape[0]
    out_a[8] = _pmax_into(theta0, step, pa, search_lo, search_hi, half_width, degree, sa, out_a)
    out_b[8] = _pmax_into(theta0, step, pb, search_lo, search_hi, half_width, degree, sb, out_b)
    net_a, net_b = _dot4_pair(pa, pb, w_net, 0, n)
    gross_a, gross_b = _dot4_pair(pa, pb, w_gross, max(min(i_gross0, n - 1), 0), max(min(i_gross1, n), 0))
    _imep_into(net_a, gross_a, v_swept, out_a)
    _imep_into(net_b, gross_b, v_swept, out_b)
    _heat_increments(pa, vol, i_hr0, i_hr1, n_poly, qa)
    _heat_increments(pb, vol, i_hr0, i_hr1, n_poly, qb)
    for j in range(1, qa.shape[0]):
        qa[j] += qa[j - 1]
        qb[j] += qb[j - 1]
    _mfb_into(theta0, step, i_hr0, qa, out_a)
    _mfb_into(theta0, step, i_hr0, qb, out_b)
    _combustion_into(theta0, step, pa, vol, lnv, qa, i_hr0, ra, cidx, cpar, out_a)
    _combustion_into(theta0, step, pb, vol, lnv, qb, i_hr0, rb, cidx, cpar, out_b)


def _prepared(geometry: EngineGeometry, cfg: MetricsConfig, theta0: float, step: float, n: int) -> tuple:
    """The per-grid constants of the kernel (volume table, window indices), cached."""
    key = (geometry, cfg, theta0, step, n)
    prep = _PREPARED.get(key)
    if prep is None:
        vol = _volume_table(geometry, theta0, step, n)
        idx = lambda a: int(np.ceil((a - theta0) / step - 1e-6))  # noqa: E731 - first index >= angle
        g0, g1 = max(min(idx(-180.0), n - 1), 0), max(min(idx(180.0) + 1, n), 0)
        prep = (vol, trapezoid_weights(vol, 0, n), trapezoid_weights(vol, g0, g1),
                float(cfg.pmax_search_deg[0]), float(cfg.pmax_search_deg[1]),
                float(cfg.pmax_fit_half_width_deg), int(cfg.pmax_fit_degree), idx(-180.0), idx(180.0) + 1,
                idx(cfg.hr_window_deg[0]), idx(cfg.hr_window_deg[1]) + 1, float(cfg.polytropic_n),
                float(geometry.swept_volume_m3), *_combustion_par(geometry, cfg, vol, idx, step))
        if len(_PREPARED) > 256:
            _PREPARED.clear()
        _PREPARED[key] = prep
    return prep


def _combustion_par(geometry: EngineGeometry, cfg: MetricsConfig, vol: np.ndarray, idx: Callable[[float], int],
                    step: float) -> tuple:
    """The constants of :func:`_combustion_into`: ``ln V`` on the grid, the window indices (``cidx``:
    compression and expansion fits, dp/dtheta search, its half width and the wall heat's stride, in
    points) and ``cpar`` (bore, stroke, IVC and wall temperatures, Woschni's C1 and C2, swept volume,
    V and ln V at IVC, the misfire heat ratio, the fraction of the start of combustion)."""
    n = vol.shape[0]
    clip = lambda i: max(min(i, n), 0)  # noqa: E731
    cidx = np.array([clip(idx(cfg.compression_fit_deg[0])), clip(idx(cfg.compression_fit_deg[1]) + 1),
                     clip(idx(cfg.expansion_fit_deg[0])), clip(idx(cfg.expansion_fit_deg[1]) + 1),
                     clip(idx(cfg.dpdtheta_search_deg[0])), clip(idx(cfg.dpdtheta_search_deg[1]) + 1),
                     max(1, int(round(cfg.dpdtheta_half_width_deg / step))),
                     max(1, int(round(cfg.wall_heat_step_deg / step)))], dtype=np.int64)
    v_ivc = float(geometry.cylinder_volume_m3(np.array([cfg.ivc_deg]))[0])
    cpar = np.array([geometry.bore_m, geometry.stroke_m, cfg.ivc_temperature_k, cfg.wall_temperature_k,
                     cfg.woschni_c1, cfg.woschni_c2_m_s_k, geometry.swept_volume_m3, v_ivc, np.log(v_ivc),
                     cfg.misfire_heat_ratio, cfg.combustion_start_fraction], dtype=np.float64)
    return np.log(vol), cidx, cpar


def _spacing(sample_step_deg: float | None, step_deg: float) -> float:
    """The samples' spacing in grid steps (1: the grid's, or finer)."""
    if sample_step_deg is None or not np.isfinite(sample_step_deg):
        return 1.0
    if not sample_step_deg > 0.0:
        raise ValueError(f"sample_step_deg must be > 0, got {sample_step_deg}")
    return float(sample_step_deg) / float(step_deg)


def _grid_of(th: np.ndarray) -> tuple:
    n = th.shape[0]
    return float(th[0]), float(th[-1] - th[0]) / (n - 1), n


@numba.njit(cache=True, nogil=True)
def _cycle_metrics_rows(theta0, step, p_rows, spacings, speeds, vol, w_net, w_gross, search_lo, search_hi, half_width,
                        degree, i_gross0, i_gross1, i_hr0, i_hr1, n_poly, v_swept, lnv, cidx, cpar, out):
    """:func:`_cycle_metrics_kernel` for every row of ``p_rows`` (n_cycles, n) into ``out``
    (n_cycles, N_FIGURES), two rows at a time (:func:`_cycle_metrics_pair`); ``spacings``, ``speeds`` (n_cycles,)."""
    n_rows = p_rows.shape[0]
    qa, qb = np.empty(i_hr1 - i_hr0), np.empty(i_hr1 - i_hr0)
    for r in range(0, n_rows - 1, 2):
        _cycle_metrics_pair(theta0, step, p_rows[r], p_rows[r + 1], spacings[r], spacings[r + 1], speeds[r],
                            speeds[r + 1], vol, w_net, w_gross, search_lo, search_hi, half_width, degree, i_gross0,
                            i_gross1, i_hr0, i_hr1, n_poly, v_swept, lnv, cidx, cpar, out[r], out[r + 1], qa, qb)
    if n_rows % 2:
        _cycle_metrics_kernel(theta0, step, p_rows[n_rows - 1], spacings[n_rows - 1], speeds[n_rows - 1], vol, w_net,
                              w_gross, search_lo, search_hi, half_width, degree, i_gross0, i_gross1, i_hr0, i_hr1,
                              n_poly, v_swept, lnv, cidx, cpar, out[n_rows - 1])


def run_spans(n_cycles: int, runs: Sequence | None) -> list[tuple[int, int, np.ndarray | None]]:
    """The cycles ``0 .. n_cycles - 1`` as ``(start, stop, rows or None)`` spans: each run of
    ``runs`` (``(start, rows)`` pairs in order, a ``CyclesOut.fine_runs``) as one span with its rows,
    the cycles between runs as single-cycle spans without rows."""
    spans: list[tuple[int, int, np.ndarray | None]] = []
    i = 0
    for start, rows in (runs or ()):
        spans += [(k, k + 1, None) for k in range(i, start)] + [(start, start + rows.shape[0], rows)]
        i = start + rows.shape[0]
    return spans + [(k, k + 1, None) for k in range(i, n_cycles)]


def cycle_metrics_array(ccs: Sequence[CylinderCycle], geometry: EngineGeometry, config: MetricsConfig | None = None,
                        runs: Sequence[tuple[int, np.ndarray]] | None = None,
                        sample_step_deg: ArrayLike | None = None, speed_rpm: ArrayLike | None = None) -> np.ndarray:
    """The figures of many cylinder cycles as an array (n_cycles, N_FIGURES), columns in the
    order of :data:`FIGURES`; one kernel call per run of cycles
    that :mod:`.cycles` produced together (``runs``: its ``CyclesOut.fine_runs``; cycles
    outside the runs, or all without them, one call each).

    ``sample_step_deg`` (scalar or one per cycle): the crank angle between the ADC samples the
    fine grid was interpolated from, at each cycle's speed (None: the grid's step or finer).
    Where the samples are coarser than the grid, the interpolated values between them are not
    independent: the Pmax rule counts its standard errors on the samples (:func:`_pmax_into`).
    ``speed_rpm`` (scalar or one per cycle; None: from each cycle's ``t_start_s`` and ``t_end_s``, the
    times of its -360 and +360 deg): the speed of Woschni's wall heat (NaN: no gross heat release).
    """
    cfg = config if config is not None else MetricsConfig()
    out = np.empty((len(ccs), N_FIGURES))
    sample_step = np.broadcast_to(np.asarray(np.nan if sample_step_deg is None else sample_step_deg,
                                             dtype=np.float64), (len(ccs),))
    if speed_rpm is None:  # 720 deg between the window's ends: rpm = 720 / 6 / dt
        with np.errstate(divide="ignore", invalid="ignore"):
            speed = 120.0 / np.array([cc.t_end_s - cc.t_start_s for cc in ccs], dtype=np.float64)
    else:
        speed = np.broadcast_to(np.asarray(speed_rpm, dtype=np.float64), (len(ccs),))
    for i, j, rows in run_spans(len(ccs), runs):
        theta0, step, n = _grid_of(ccs[i].theta_local_deg)
        prep = _prepared(geometry, cfg, theta0, step, n)
        spacing = np.nan_to_num(sample_step[i:j] / step, nan=1.0)
        if rows is None:
            p = np.ascontiguousarray(ccs[i].p_bar, dtype=np.float64)
            _cycle_metrics_kernel(theta0, step, p, float(spacing[0]), float(speed[i]), *prep, out[i])
        else:
            _cycle_metrics_rows(theta0, step, rows, spacing, np.ascontiguousarray(speed[i:j]), *prep, out[i:j])
    return out


def grid_metrics(theta0_deg: float, step_deg: float, p_rows: np.ndarray, geometry: EngineGeometry,
                 config: MetricsConfig | None = None, sample_step_deg: float | None = None,
                 speed_rpm: ArrayLike | None = None) -> np.ndarray:
    """The figures of :data:`FIGURES` for every row of ``p_rows`` (n_rows, n), (n_rows, N_FIGURES).

    Every row is one cylinder cycle on the same uniform local grid ``theta0_deg + step_deg k``,
    which must span -360 .. 360 deg (the net IMEP is the trapezoidal sum over the whole
    grid); the kernel of :func:`cycle_metrics_array` (``sample_step_deg`` as there; ``speed_rpm``,
    scalar or one per row: the speed of the wall heat, None: not known, no gross heat release).
    """
    cfg = config if config is not None else MetricsConfig()
    p = np.ascontiguousarray(p_rows, dtype=np.float64)
    if p.ndim != 2:
        raise ValueError(f"p_rows must have shape (n_rows, n), got {p.shape}")
    n = p.shape[1]
    if theta0_deg > -360.0 + 1e-9 or theta0_deg + step_deg * (n - 1) < 360.0 - 1e-9:
        raise ValueError(f"the grid {theta0_deg:g} .. {theta0_deg + step_deg * (n - 1):g} deg must span "
                         "-360 .. 360 deg")
    out = np.empty((p.shape[0], N_FIGURES))
    if p.shape[0]:
        spacings = np.full(p.shape[0], _spacing(sample_step_deg, step_deg))
        speeds = np.ascontiguousarray(np.broadcast_to(np.asarray(np.nan if speed_rpm is None else speed_rpm,
                                                                 dtype=np.float64), (p.shape[0],)))
        _cycle_metrics_rows(float(theta0_deg), float(step_deg), p, spacings, speeds,
                            *_prepared(geometry, cfg, float(theta0_deg), float(step_deg), n), out)
    return out


def combustion_classes(figures: np.ndarray, cylinders: Sequence[int], reference: tuple = (),
                       config: MetricsConfig | None = None) -> tuple[np.ndarray, tuple]:
    """The combustion class of each row of kernel figures, and the new ``reference``: the one rule.

    The heat ratio ``r`` (net heat release over ``p V`` at IVC from the compression's fit: the heat
    per trapped charge, ~0 for a misfire, 15-25 for a stoichiometric charge burnt) against ``R``, the
    median of the cylinder's last ``combustion_reference_cycles`` fired (not misfired) cycles:
    ``MISFIRE`` where ``r < misfire_heat_ratio`` or ``r < misfire_share R``, else ``PARTIAL_BURN`` where
    ``r < partial_burn_share R``, else ``NORMAL``; ``UNKNOWN`` without a ratio. With fewer than four
    cycles in it ``R`` is their largest (a cylinder's first cycle has none: only the absolute misfire
    rule). The rows must be in cycle order;
    ``reference`` ((cylinder, ratios), ...) carries the ratios from one call to the next, so the classes
    do not depend on how the cycles were split into calls.

    Parameters
    ----------
    figures : ndarray (n, N_FIGURES)
        Rows of :func:`cycle_metrics_array` / :func:`grid_metrics`.
    cylinders : sequence of int (n,)
        The cylinder of each row.
    """
    cfg = config if config is not None else MetricsConfig()
    last = {c: list(r) for c, r in reference}
    out = np.zeros(len(cylinders), dtype=np.int64)
    for k, (cyl, ratio) in enumerate(zip(cylinders, np.asarray(figures, dtype=np.float64)[:, _K_RATIO].tolist())):
        if ratio != ratio:
            continue
        seen = last.setdefault(int(cyl), [])
        ref = _median(seen) if len(seen) >= 4 else max(seen, default=np.nan)
        if ratio < cfg.misfire_heat_ratio or ratio < cfg.misfire_share * ref:
            out[k] = CombustionClass.MISFIRE
            continue
        out[k] = CombustionClass.PARTIAL_BURN if ratio < cfg.partial_burn_share * ref else CombustionClass.NORMAL
        seen.append(ratio)
        del seen[:-cfg.combustion_reference_cycles]
    return out, tuple((c, tuple(r)) for c, r in sorted(last.items()))


def _median(values: list) -> float:
    """``np.median`` of a short list of numbers without NaN, in Python (the same value: the middle one,
    or the two middle ones' sum halved)."""
    s = sorted(values)
    h = len(s) // 2
    return s[h] if len(s) % 2 else (s[h - 1] + s[h]) / 2.0


#: Per-grid constants of the metrics kernels (volume table, window indices), by
#: (geometry, config, theta0, step, n): every cycle of a run shares a few grids.
_PREPARED: dict = {}


def heat_release_trace(theta0_deg: float, step_deg: float, p_bar: ArrayLike, geometry: EngineGeometry,
                       config: MetricsConfig | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The apparent heat release of one cylinder cycle over ``hr_window_deg``: the trace behind
    MFB10/50/90 and ``heat_net_j``, by the kernel's own rule (:func:`_heat_increments`, ``polytropic_n``).

    Parameters
    ----------
    theta0_deg, step_deg : float
        The uniform local grid ``theta0_deg + step_deg k`` of ``p_bar`` (deg, 0 = the cylinder's firing TDC).
    p_bar : array_like, shape (n,)
        Pegged absolute pressure, bar; the grid must cover ``hr_window_deg``.
    geometry : EngineGeometry
    config : MetricsConfig, optional

    Returns
    -------
    theta_deg : ndarray
        The grid points inside the window, deg (local).
    q_cum_j : ndarray
        Cumulative net heat release from the window's start, J (its last value is ``heat_net_j``).
    dq_j_deg : ndarray
        Its rate, J/deg: each increment over its step, at the step's end (0 at the window's start).
    """
    cfg = config if config is not None else MetricsConfig()
    p = np.ascontiguousarray(p_bar, dtype=np.float64)
    theta0, step, n = float(theta0_deg), float(step_deg), p.shape[0]
    i0 = int(np.ceil((cfg.hr_window_deg[0] - theta0) / step - 1e-6))
    i1 = int(np.ceil((cfg.hr_window_deg[1] - theta0) / step - 1e-6)) + 1
    if i0 < 0 or i1 > n:
        raise ValueError(f"the grid {theta0:g} .. {theta0 + step * (n - 1):g} deg does not cover the heat-release "
                         f"window {cfg.hr_window_deg[0]:g} .. {cfg.hr_window_deg[1]:g} deg")
    q = np.empty(i1 - i0)
    _heat_increments(p, _volume_table(geometry, theta0, step, n), i0, i1, float(cfg.polytropic_n), q)
    return theta0 + step * np.arange(i0, i1), np.cumsum(q), q / step


def pressure_rise_trace(step_deg: float, p_bar: ArrayLike, config: MetricsConfig | None = None) -> np.ndarray:
    """The pressure rise rate dp/dtheta of a trace on a uniform grid, bar/deg, by the rule of the
    figure ``dpdtheta_max_bar_deg``: at every point the slope of the least-squares line through the
    points within +-``dpdtheta_half_width_deg`` of it (NaN within that distance of the ends); the
    same length as ``p_bar``."""
    cfg = config or MetricsConfig()
    p = np.asarray(p_bar, dtype=np.float64)
    h = max(1, int(round(cfg.dpdtheta_half_width_deg / float(step_deg))))
    out = np.full(p.shape[0], np.nan)
    if p.shape[0] < 2 * h + 1:
        return out
    k = np.arange(-h, h + 1, dtype=np.float64)
    out[h:p.shape[0] - h] = np.convolve(p, k[::-1], mode="valid") / (float(np.sum(k * k)) * float(step_deg))
    return out
