"""Plain-NumPy reference oracles of the processing kernels (``crankpress.process``).

Each function here is the readable, unoptimised definition a numba kernel of
:mod:`crankpress.process` must match; the tests compare the two. They live in tests/
so that the production modules carry only the code that runs.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, make_dataclass
from typing import Any

import numpy as np
import scipy.signal
from numpy.typing import ArrayLike

from crankpress.conventions import CYCLE_DEG, PA_PER_BAR
from crankpress.engine import EngineGeometry
from crankpress.process.edges import EdgeTimes
from crankpress.process.interp import lagrange4
from crankpress.process.metrics import FIGURES, MetricsConfig, _cycle_metrics_kernel, _grid_of, _prepared
from crankpress.process.pressure import _SIXTH
from crankpress.process.revolutions import (
    GLITCH_RATIO,
    INDEX_MARK_FRACTION,
    Revolutions,
    RevolutionState,
    pending_edges,
)
from crankpress.process.state import evolve

# -- readable definitions of the per-cycle figures (the metrics kernel is tested against them) --

CycleFigures = make_dataclass(
    "CycleFigures", [("cycle", int), ("cylinder", int), *((name, float) for name in FIGURES)], frozen=True,
    namespace={"__doc__": """The figures of one cylinder cycle as the tests compare them (the columns of the kernel).

    ``CycleFigures(cycle, cylinder, *FIGURES)``. Not a recorded block: the pipeline writes
    :class:`crankpress.recording.blocks.CycleMetrics` (which adds the firing TDC and the
    time, and leaves out ``heat_j``) from the rows of :func:`cycle_metrics_array`.
    """})
CycleFigures.__module__ = __name__


def _quartic_peak(th, p, i, h, half_width_deg, degree):
    """The maximum of a least-squares polynomial through samples ``i - h .. i + h``: (value, angle,
    residual variance per degree of freedom, number of samples)."""
    lo, hi = max(i - h, 0), min(i + h + 1, th.shape[0])
    x = (th[lo:hi] - th[i]) / half_width_deg
    coef = np.polyfit(x, p[lo:hi], degree)
    var = float(np.sum((p[lo:hi] - np.polyval(coef, x)) ** 2)) / max(hi - lo - degree - 1, 1)
    # vertex: the stationary point of the fitted polynomial nearest the top sample
    roots = np.roots(np.polyder(coef))
    roots = roots[np.isreal(roots)].real
    roots = roots[np.abs(roots) <= 1.0]
    if roots.size == 0:
        return float(p[i]), float(th[i]), var, hi - lo
    u = roots[np.argmax(np.polyval(coef, roots))]
    return float(np.polyval(coef, u)), float(th[i] + u * half_width_deg), var, hi - lo


def sampling_bound(p: np.ndarray, i: int) -> float:
    """The highest value a concave peak through samples ``i - 2 .. i + 2`` reaches between ``i - 1``
    and ``i + 1``: the crossing of the secants either side of each interval, extended over it."""
    best = float(p[i])
    for a in (i - 1, i):
        b = a + 1
        if a < 1 or b > len(p) - 2:
            continue
        s1, s2 = p[a] - p[a - 1], p[b + 1] - p[b]
        if s1 > s2:
            x = np.clip((p[b] - p[a] + s1 * a - s2 * b) / (s1 - s2), a, b)
            best = max(best, min(p[a] + s1 * (x - a), p[b] + s2 * (x - b)))
    return best


def noise_var(p: np.ndarray, h: int, degree: int = 4, corr: float = 1.0) -> float:
    """The noise variance of ``p`` as the Pmax rule sees it: the median residual variance of a
    degree-``degree`` least-squares polynomial on blocks of ``2 h + 1`` samples tiling ``p``
    (centred; three blocks of a third of ``p`` when fewer fit, 0 when those are shorter than
    ``degree + 3``), blocks with a NaN left out, divided by the median's bias ``(1 - 2 / 9k)^3``
    of a chi-square with ``k = dof / corr`` degrees of freedom (``corr`` samples per independent one)."""
    length = 2 * h + 1
    nb = len(p) // length
    if nb < 3:
        length, nb = len(p) // 3, 3
        if length < degree + 3:
            return 0.0
    x = np.linspace(-1.0, 1.0, length)
    s0 = (len(p) - nb * length) // 2
    dof = length - degree - 1
    v = [float(np.sum((y - np.polyval(np.polyfit(x, y, degree), x)) ** 2)) / dof
         for y in (p[s0 + b * length:s0 + (b + 1) * length] for b in range(nb)) if not np.isnan(y).any()]
    if not v:
        return 0.0
    return float(np.median(v)) / (1.0 - 2.0 / (9.0 * max(dof / corr, 1.0))) ** 3


def pmax_refined(theta_deg: ArrayLike, p_bar: ArrayLike, search_deg: tuple[float, float] = (-90.0, 120.0),
                 half_width_deg: float = 8.0, degree: int = 4, noise_allowance: float = 3.0,
                 floor_rel: float = 1e-4, sample_step_deg: float | None = None) -> tuple[float, float]:
    """Pmax (bar) and its angle (deg): the top sample refined by a least-squares quartic over
    ``half_width_deg`` either side. A fit at or below the 3-point parabola's vertex stands; one
    above it stands if it stays below :func:`sampling_bound` plus ``noise_allowance`` noise sigmas
    (:func:`noise_var` over the search window) and leaves a residual variance below
    ``sigma^2 (1 + noise_allowance sqrt(2 / dof)) + (floor_rel top)^2``, ``dof`` counted on the
    samples (``sample_step_deg``, the grid's step when None or finer); else it is retried on half
    the window, down to five samples, then the parabola's vertex is taken.

    Parameters
    ----------
    theta_deg, p_bar : ndarray (n,)
        Uniform angle grid (deg) and pressure (bar).
    """
    th = np.asarray(theta_deg, dtype=np.float64)
    p = np.asarray(p_bar, dtype=np.float64)
    ia, ib = np.searchsorted(th, search_deg)
    i = ia + int(np.argmax(p[ia:ib]))
    step = th[1] - th[0]
    h = max(1, int(round(half_width_deg / step)))
    pmax, theta, var, m = _quartic_peak(th, p, i, h, half_width_deg, degree)
    vertex, delta = p[i], 0.0
    if 0 < i < len(p) - 1 and p[i - 1] - 2 * p[i] + p[i + 1] < 0:
        ym, yp = p[i - 1], p[i + 1]
        delta = float(np.clip(0.5 * (ym - yp) / (ym - 2 * p[i] + yp), -0.5, 0.5))
        vertex = p[i] - 0.25 * (ym - yp) * delta
    corr = max(1.0, (sample_step_deg or step) / step)
    k = ia
    while k < ib - 1 and np.isnan(p[k]):
        k += 1
    sigma = np.sqrt(noise_var(p[k:ib], h, degree, corr))
    bound = max(vertex, sampling_bound(p, i)) + noise_allowance * sigma
    h_min = max(2, (degree + 1) // 2)
    while True:
        dof = max((m - degree - 1) / corr, 1.0)
        limit = sigma ** 2 * (1 + noise_allowance * np.sqrt(2.0 / dof)) + (floor_rel * p[i]) ** 2
        if pmax <= vertex or (pmax <= bound and var <= limit):
            return pmax, theta
        if h <= h_min:
            return float(vertex), float(th[i] + delta * step)
        h = max(h // 2, h_min)
        pmax, theta, var, m = _quartic_peak(th, p, i, h, step * h, degree)


def imep_bar(theta_local_deg: ArrayLike, p_bar: ArrayLike, geometry: EngineGeometry, lo_deg: float = -360.0,
             hi_deg: float = 360.0) -> float:
    """Indicated mean effective pressure between two local angles, bar (trapezoidal)."""
    th = np.asarray(theta_local_deg, dtype=np.float64)
    i0 = int(np.searchsorted(th, lo_deg - 1e-9))
    i1 = int(np.searchsorted(th, hi_deg + 1e-9))
    th, p = th[i0:i1], np.asarray(p_bar, dtype=np.float64)[i0:i1]
    dv = np.diff(geometry.cylinder_volume_m3(th))
    return float(np.sum(0.5 * (p[1:] + p[:-1]) * dv) / geometry.swept_volume_m3)


def apparent_heat_release_j(theta_local_deg: ArrayLike, p_bar: ArrayLike, geometry: EngineGeometry,
                            polytropic_n: float = 1.30) -> np.ndarray:
    """Cumulative apparent heat release from the first angle, J.

    Parameters
    ----------
    theta_local_deg : ndarray (n,)
        Cylinder-local crank angle, deg, increasing.
    p_bar : ndarray (n,)
        Absolute cylinder pressure, bar.
    geometry : EngineGeometry
    polytropic_n : float
        Polytropic exponent (> 1).

    Returns
    -------
    ndarray (n,)
        ``Q[0] = 0``, J.
    """
    if not polytropic_n > 1.0:
        raise ValueError(f"polytropic_n must be > 1, got {polytropic_n}")
    th = np.asarray(theta_local_deg, dtype=np.float64)
    p = np.asarray(p_bar, dtype=np.float64) * PA_PER_BAR
    v = geometry.cylinder_volume_m3(th)
    pm, vm = 0.5 * (p[1:] + p[:-1]), 0.5 * (v[1:] + v[:-1])
    dq = (polytropic_n * pm * np.diff(v) + vm * np.diff(p)) / (polytropic_n - 1.0)
    return np.concatenate(([0.0], np.cumsum(dq)))


def mfb_angles_deg(theta_local_deg: ArrayLike, q_j: ArrayLike,
                   fractions: Sequence[float] = (0.1, 0.5, 0.9)) -> np.ndarray:
    """Angles (deg) where ``q / q[-1]`` first reaches each fraction (NaN if never)."""
    th = np.asarray(theta_local_deg, dtype=np.float64)
    x = np.asarray(q_j, dtype=np.float64)
    total = x[-1]
    out = np.full(len(fractions), np.nan)
    if not total > 0:
        return out
    x = x / total
    for j, f in enumerate(fractions):
        i = int(np.argmax(x >= f))
        if x[i] < f or i == 0:
            continue
        out[j] = th[i - 1] + (f - x[i - 1]) / (x[i] - x[i - 1]) * (th[i] - th[i - 1])
    return out


def polytropic_fit(theta_local_deg: ArrayLike, p_bar: ArrayLike, geometry: EngineGeometry,
                   window_deg: tuple[float, float]) -> tuple[float, float]:
    """``(n, ln C)`` of ``p V^n = C`` (bar, m^3): the least-squares line of ``ln p`` on ``ln V`` over the window."""
    th = np.asarray(theta_local_deg, dtype=np.float64)
    i0, i1 = np.searchsorted(th, [window_deg[0] - 1e-9, window_deg[1] + 1e-9])
    p = np.asarray(p_bar, dtype=np.float64)[i0:i1]
    if i1 - i0 < 3 or not np.all(p > 0):
        return float("nan"), float("nan")
    slope, intercept = np.polyfit(np.log(geometry.cylinder_volume_m3(th[i0:i1])), np.log(p), 1)
    return float(-slope), float(intercept)


def max_dpdtheta(theta_local_deg: ArrayLike, p_bar: ArrayLike, window_deg: tuple[float, float],
                 half_width_deg: float) -> tuple[float, float]:
    """Max dp/dtheta (bar/deg) and its angle: the slope of the least-squares line over +-``half_width_deg``
    at every point of the window, the highest refined by the vertex of the parabola through it and its two
    neighbours."""
    th = np.asarray(theta_local_deg, dtype=np.float64)
    p = np.asarray(p_bar, dtype=np.float64)
    step = th[1] - th[0]
    h = max(1, int(round(half_width_deg / step)))
    k = np.arange(-h, h + 1)
    slope = np.correlate(p, k.astype(np.float64), mode="valid") / (step * np.sum(k * k))  # centred on h .. n-h-1
    i0, i1 = np.searchsorted(th, [window_deg[0] - 1e-9, window_deg[1] + 1e-9])
    i0, i1 = max(i0, h), min(i1, len(p) - h)
    d = slope[i0 - h:i1 - h]
    j = int(np.nanargmax(d))
    value, delta = d[j], 0.0
    if 0 < j < len(d) - 1 and d[j - 1] - 2 * d[j] + d[j + 1] < 0:
        delta = float(np.clip(0.5 * (d[j - 1] - d[j + 1]) / (d[j - 1] - 2 * d[j] + d[j + 1]), -0.5, 0.5))
        value = d[j] - 0.25 * (d[j - 1] - d[j + 1]) * delta
    return float(value), float(th[i0 + j] + delta * step)


def woschni_wall_heat_j(theta_local_deg: ArrayLike, p_bar: ArrayLike, geometry: EngineGeometry, speed_rpm: float,
                        n_compression: float, ln_c: float, config: MetricsConfig) -> float:
    """Heat to the walls over the heat-release window by Woschni's correlation (J), every
    ``wall_heat_step_deg`` and at the window's end, trapezoidal: ``h = 3.26 B^-0.2 p_kPa^0.8 T^-0.55 w^0.8``,
    ``w = C1 S_p + C2 V_s T_ivc / (p V)_ivc (p - p_mot)``, ``T = T_ivc p V / (p V)_ivc``, ``p_mot = C / V^n``
    and ``(p V)_ivc`` from the compression's fit, walls ``A = pi B^2 / 2 + 4 V / B``."""
    th = np.asarray(theta_local_deg, dtype=np.float64)
    i0, i1 = np.searchsorted(th, [config.hr_window_deg[0] - 1e-9, config.hr_window_deg[1] + 1e-9])
    stride = max(1, int(round(config.wall_heat_step_deg / (th[1] - th[0]))))
    idx = np.unique(np.append(np.arange(i0, i1, stride), i1 - 1))
    p, th = np.asarray(p_bar, dtype=np.float64)[idx], th[idx]
    v = geometry.cylinder_volume_m3(th)
    v_ivc = float(geometry.cylinder_volume_m3(np.array([config.ivc_deg]))[0])
    pv_ivc = np.exp(ln_c) * v_ivc ** (1.0 - n_compression)
    t_k = config.ivc_temperature_k * p * v / pv_ivc
    p_mot = np.exp(ln_c) / v ** n_compression
    sp = 2.0 * geometry.stroke_m * speed_rpm / 60.0
    w = (config.woschni_c1 * sp + config.woschni_c2_m_s_k * geometry.swept_volume_m3 * config.ivc_temperature_k
         / pv_ivc * np.maximum(p - p_mot, 0.0))
    b = geometry.bore_m
    h = 3.26 * b ** -0.2 * (100.0 * p) ** 0.8 * t_k ** -0.55 * w ** 0.8
    dq = h * (np.pi * b * b / 2 + 4 * v / b) * (t_k - config.wall_temperature_k) / (6.0 * speed_rpm)
    return float(np.trapezoid(dq, th))


def point_statistics(metrics: Sequence[Any]) -> dict:
    """Test-point statistics of a list of :class:`CycleFigures`.

    Returns
    -------
    dict
        ``{"all": {...}, 1: {...}, 2: {...}, ...}`` per cylinder; each maps
        ``"<field>_mean"`` and ``"<field>_std"`` for every figure, plus ``n_cycles``,
        ``cov_imep_net_pct`` and ``cov_pmax_pct`` (100 std / mean).
    """
    if not metrics:
        raise ValueError("point_statistics needs at least one cycle")
    rows = [asdict(m) for m in metrics]
    names = [k for k in rows[0] if k not in ("cycle", "cylinder")]

    def stats(sel: list[dict]) -> dict:
        d: dict[str, float] = {"n_cycles": len(sel)}
        for f in names:
            v = np.array([r[f] for r in sel], dtype=np.float64)
            d[f + "_mean"] = float(np.nanmean(v))
            d[f + "_std"] = float(np.nanstd(v, ddof=1)) if len(sel) > 1 else 0.0
        d["cov_imep_net_pct"] = 100.0 * d["imep_net_bar_std"] / d["imep_net_bar_mean"]
        d["cov_pmax_pct"] = 100.0 * d["pmax_bar_std"] / d["pmax_bar_mean"]
        return d

    out = {"all": stats(rows)}
    for c in sorted({r["cylinder"] for r in rows}):
        out[c] = stats([r for r in rows if r["cylinder"] == c])
    return out


def cycle_metrics(cc: Any, geometry: EngineGeometry,
                  config: MetricsConfig | None = None) -> Any:
    """Figures of one :class:`~crankpress.process.cycle_store.CylinderCycle` by the production
    kernel (the one-cycle call of :func:`crankpress.process.metrics.cycle_metrics_array`), as
    a :class:`CycleFigures` to compare with :func:`cycle_metrics_reference`."""
    cfg = config if config is not None else MetricsConfig()
    theta0, step, n = _grid_of(cc.theta_local_deg)
    p = cc.p_bar
    if p.dtype != np.float64 or not p.flags.c_contiguous:
        p = np.ascontiguousarray(p, dtype=np.float64)
    out = np.empty(len(FIGURES))
    speed = 120.0 / (cc.t_end_s - cc.t_start_s) if cc.t_end_s > cc.t_start_s else float("nan")
    _cycle_metrics_kernel(theta0, step, p, 1.0, speed, *_prepared(geometry, cfg, theta0, step, n), out)
    return CycleFigures(cc.cycle, cc.cylinder, *out.tolist())


def put_rows_reference(store, store_t, row, gap, vals, t):
    """Plain-NumPy reference of :func:`crankpress.process.cycle_store._put_rows` (in place)."""
    store[:, row:row + gap] = np.nan
    store_t[row:row + gap] = np.nan
    store[:, row + gap:row + gap + vals.shape[0]] = vals.T
    store_t[row + gap:row + gap + t.shape[0]] = t


def column_mean_reference(x, i0, i1):
    """Plain-NumPy reference of :func:`crankpress.process.cycle_store._column_mean`."""
    v = x[i0:i1]
    return np.nan if np.isnan(v).any() else float(v.mean())


def peg_reference(values, r0, n, i_abs, step, xp, fp, theta_sub=0.0):
    """Plain-NumPy reference of :func:`crankpress.process.pegging._peg_kernel`: (theta, p) or the first NaN index."""
    raw = values[r0:r0 + n]
    if np.isnan(raw).any():
        return int(np.argmax(np.isnan(raw)))
    theta = (i_abs + np.arange(n)) * step
    return theta - theta_sub, raw + np.interp(theta, xp, fp)


def merge_owner_reference(theta, base, tdc, half, p_cyl):
    """Plain-NumPy reference of :func:`crankpress.process.merging._merge_owner`: (owner, p)."""
    local = np.mod(theta[:, None] - base - tdc[None, :] + 360.0, CYCLE_DEG) - 360.0
    owner = np.argmax((local >= -half) & (local < half), axis=1)
    return owner, p_cyl[np.arange(theta.shape[0]), owner]


def cycle_metrics_reference(cc, geometry: EngineGeometry, config: MetricsConfig | None = None) -> CycleFigures:
    """Plain-NumPy version of :func:`crankpress.process.metrics.cycle_metrics` (the reference of the tests)."""
    cfg = config if config is not None else MetricsConfig()
    th, p = cc.theta_local_deg, cc.p_bar
    pmax, theta_pmax = pmax_refined(th, p, cfg.pmax_search_deg, cfg.pmax_fit_half_width_deg,
                                    cfg.pmax_fit_degree)
    net = imep_bar(th, p, geometry, -360.0, 360.0)
    gross = imep_bar(th, p, geometry, -180.0, 180.0)
    i0, i1 = np.searchsorted(th, [cfg.hr_window_deg[0] - 1e-9, cfg.hr_window_deg[1] + 1e-9])
    q = apparent_heat_release_j(th[i0:i1], p[i0:i1], geometry, cfg.polytropic_n)
    mfb = mfb_angles_deg(th[i0:i1], q, (0.1, 0.5, 0.9, cfg.combustion_start_fraction))
    ia, ib = np.searchsorted(th, cfg.pmax_search_deg)
    n_c, ln_c = polytropic_fit(th, p, geometry, cfg.compression_fit_deg)
    n_e, _ = polytropic_fit(th, p, geometry, cfg.expansion_fit_deg)
    dpdt, theta_dpdt = max_dpdtheta(th, p, cfg.dpdtheta_search_deg, cfg.dpdtheta_half_width_deg)
    speed = 120.0 / (cc.t_end_s - cc.t_start_s) if cc.t_end_s > cc.t_start_s else float("nan")
    wall = woschni_wall_heat_j(th, p, geometry, speed, n_c, ln_c, cfg) if speed > 0 else float("nan")
    v_ivc = float(geometry.cylinder_volume_m3(np.array([cfg.ivc_deg]))[0])
    ratio = float(q[-1]) / (np.exp(ln_c) * v_ivc ** (1.0 - n_c) * PA_PER_BAR)
    cls = 0.0 if np.isnan(ratio) else (3.0 if ratio < cfg.misfire_heat_ratio else 1.0)  # the misfire part
    return CycleFigures(cc.cycle, cc.cylinder, pmax, theta_pmax, net, gross, gross - net,
                        float(mfb[0]), float(mfb[1]), float(mfb[2]), float(np.max(p[ia:ib])), float(q[-1]),
                        float(q[-1]) + wall, n_c, n_e, dpdt, theta_dpdt, float(mfb[3]), float(mfb[0] - mfb[3]),
                        float(mfb[2] - mfb[0]), cls, ratio)


def _check(marks: np.ndarray, ppr: int, before: int | None, after: int) -> str:
    """Reason a revolution's marks are unusable, or '' if they are fine: ``before`` the fine edge
    before its mark 0 (None: none seen), ``after`` the next revolution's mark 0; every interval
    between two marks is compared with the mean of its two neighbours, the first's left one
    ending at ``before`` (when it is earlier than mark 0), the last's right one at ``after``."""
    if marks.shape[0] != ppr:
        return f"{marks.shape[0]} marks instead of {ppr}"
    intervals = np.diff(marks)
    if np.any(intervals <= 0):
        return "non-increasing edge times"
    first = 0 if before is not None and marks[0] > before else 1
    ext = np.diff(np.concatenate([[before if first == 0 else marks[0]], marks, [after]]))  # ext[k + 1]: interval k
    for k in range(first, ppr - 1):
        ratio = ext[k + 1] / (0.5 * (ext[k] + ext[k + 2]))
        if ratio > GLITCH_RATIO or ratio < 1.0 / GLITCH_RATIO:
            return f"counter glitch: interval mark {k}->{k + 1} is {ratio:.2f}x its neighbours"
    return ""


def _mark_zero_reference(deg: np.ndarray, s: int) -> int:
    """Index of mark 0 for the 1-ppr edge at ``s``: the first fine edge at or after it, or the one
    before when that lies within INDEX_MARK_FRACTION of the pitch between the two."""
    j = int(np.searchsorted(deg, s))
    if 0 < j < deg.shape[0] and s - deg[j - 1] <= INDEX_MARK_FRACTION * (deg[j] - deg[j - 1]):
        return j - 1
    return j


def revolutions_step_reference(state: RevolutionState, edges: EdgeTimes) -> tuple[RevolutionState, Revolutions]:
    """Plain-NumPy reference of :func:`crankpress.process.revolutions.revolutions_step` (one
    revolution at a time)."""
    rev, deg = pending_edges(state, edges)
    ppr = state.ppr
    rows = []
    last = int(state.last_mark_ticks[0]) if state.last_mark_ticks.shape[0] else None
    while rev.shape[0] >= 2 and deg.shape[0] and deg[-1] >= rev[1]:
        start, end = int(rev[0]), int(rev[1])
        lo = _mark_zero_reference(deg, start)
        hi = max(lo, lo + _mark_zero_reference(deg[lo:], end))
        marks = deg[lo:hi]
        before = int(deg[lo - 1]) if lo > 0 else last
        reason = _check(marks, ppr, before, int(deg[hi]))
        rows.append((start, end, marks if not reason else None, marks.shape[0], reason))
        last = int(deg[hi - 1]) if hi > 0 else last
        rev, deg = rev[1:], deg[hi:]
    n = len(rows)
    mark_ticks = np.full((n, ppr), -1, dtype=np.int64)
    for i, row in enumerate(rows):
        if row[2] is not None:
            mark_ticks[i] = row[2]
    index = np.arange(state.next_index, state.next_index + n, dtype=np.int64)
    out = Revolutions(
        index=index,
        start_ticks=np.array([r[0] for r in rows], dtype=np.int64),
        end_ticks=np.array([r[1] for r in rows], dtype=np.int64),
        mark_ticks=mark_ticks,
        valid=np.array([not r[4] for r in rows], dtype=bool),
        n_marks=np.array([r[3] for r in rows], dtype=np.int64),
        reasons=tuple((int(index[i]), r[4]) for i, r in enumerate(rows) if r[4]),
    )
    new = evolve(state, rev_ticks=rev.copy(), deg_ticks=deg.copy(), next_index=state.next_index + n,
                 last_mark_ticks=np.array([last], np.int64) if last is not None else state.last_mark_ticks)
    return new, out


def fine_reference(th, tn, j0, j1, step, fs, samples, first, scale=None, offset=None):
    """Plain-NumPy reference of :func:`crankpress.process.pressure._fine_kernel`: (t, values) of the
    covered points, or -1."""
    q = np.arange(j0, j1) * step
    t = lagrange4(th, tn, q)
    u = t * fs
    n = samples.shape[0]
    ok = (np.floor(u) >= first + 1) & (np.floor(u) <= first + n - 3)
    if not ok[0]:
        return -1 if np.floor(u[0]) < first + 1 else (t[:0], np.zeros((0, samples.shape[1])))
    m = int(np.argmin(ok)) if not ok.all() else ok.shape[0]
    i0 = np.floor(u[:m]).astype(np.int64)
    s = u[:m] - i0
    w = np.stack([-s * (s - 1) * (s - 2) * _SIXTH, (s + 1) * (s - 1) * (s - 2) * 0.5,
                  -(s + 1) * s * (s - 2) * 0.5, (s + 1) * s * (s - 1) * _SIXTH], axis=1)
    k = i0 - first
    vals = sum(w[:, i:i + 1] * samples[k - 1 + i] for i in range(4))
    if scale is not None:
        vals = vals * scale + offset
    return t[:m], vals


def backward_segments_reference(sos, x, zi_unit, segment, lookahead, n_segments):
    """Plain-NumPy reference of :func:`crankpress.process.iir._backward_segments` (``scipy.signal.sosfilt`` of each
    reversed segment from the steady state of its last sample)."""
    out = np.empty(n_segments * segment)
    for j in range(n_segments):
        seg = x[j * segment:(j + 1) * segment + lookahead][::-1]
        y, _ = scipy.signal.sosfilt(sos, seg, zi=zi_unit * seg[0])
        out[j * segment:(j + 1) * segment] = y[::-1][:segment]
    return out


def knock_reference(theta_local_deg: ArrayLike, p_bar: ArrayLike, deg_per_s: float, f_hz: float,
                    sample_rate_hz: float = 0.0, config: Any = None) -> np.ndarray:
    """SciPy reference of :func:`crankpress.process.knock.knock_rows` for one row: the band of
    :func:`crankpress.process.knock.knock_band_hz`, ``scipy.signal.butter`` high-pass and low-pass
    of order 4 and ``sosfiltfilt`` (padlen 27) over the span, then MAPO, the trapezoidal integral
    of the modulus, the first crossing of the threshold, the frequency and the RMS over the
    reference window (the :data:`crankpress.process.knock.KNOCK_FIGURES`)."""
    from crankpress.process.knock import PAD_SAMPLES, KnockConfig, knock_band_hz

    cfg = config if config is not None else KnockConfig()
    th, p = np.asarray(theta_local_deg, dtype=np.float64), np.asarray(p_bar, dtype=np.float64)
    step = (th[-1] - th[0]) / (th.size - 1)
    lo, hi, reason = knock_band_hz(f_hz, deg_per_s, step, sample_rate_hz, cfg)
    if reason:
        return np.full(5, np.nan)
    fs = deg_per_s / step
    sos = np.vstack([scipy.signal.butter(4, lo, "highpass", fs=fs, output="sos"),
                     scipy.signal.butter(4, hi, "lowpass", fs=fs, output="sos")])
    eps = 1e-6 * step
    span = (th >= min(cfg.reference_deg[0], cfg.window_deg[0]) - cfg.margin_deg - eps) & (
        th <= max(cfg.reference_deg[1], cfg.window_deg[1]) + cfg.margin_deg + eps)
    y = scipy.signal.sosfiltfilt(sos, p[span], padlen=PAD_SAMPLES)
    ts = th[span]
    win = (ts >= cfg.window_deg[0] - eps) & (ts <= cfg.window_deg[1] + eps)
    ref = (ts >= cfg.reference_deg[0] - eps) & (ts <= cfg.reference_deg[1] + eps)
    a, tw = np.abs(y[win]), ts[win]
    noise = float(np.sqrt(np.mean(y[ref] ** 2)))
    level = max(cfg.threshold_bar, cfg.noise_factor * noise)
    onset = np.nan
    above = np.nonzero(a >= level)[0]
    if above.size:
        j = int(above[0])
        onset = tw[0] if j == 0 else tw[j - 1] + (level - a[j - 1]) / (a[j] - a[j - 1]) * step
    return np.array([a.max(), np.trapezoid(a, dx=step), onset, f_hz, noise])
