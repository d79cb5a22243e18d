"""Knock figures per cylinder cycle: the band-passed pegged pressure after the firing TDC.

From a pegged :class:`~crankpress.process.cycles.CylinderCycle` (fine grid, angles local to
its firing TDC), for measured and reconstructed pressure alike:

* the **knock frequency** ``f`` of the bore, Draper's first circumferential mode
  (:func:`crankpress.engine.knock_frequency_hz`, burned gas at 2500 K, gamma 1.27);
* the **band** ``f / 2 .. 2.5 f``: it holds the first circumferential mode with its drop as
  the gas cools during expansion, the second circumferential (1.66 f) and the first radial
  (2.08 f) modes, and lies above what the smooth rise of the combustion pressure holds.
  Butterworth high-pass and low-pass of order 4 each, run forward and backward (zero
  phase: the onset is not delayed), over the span ``reference_deg[0] - margin_deg ..
  window_deg[1] + margin_deg`` with the edges of ``scipy.signal.sosfiltfilt`` (odd extension
  of 27 samples, steady-state initial conditions). The band is in Hz: on the crank-angle
  grid it follows from each cycle's speed (its 720 deg window over its duration). Its top is
  held below :data:`NYQUIST_SHARE` of the Nyquist frequency of the ADC samples and of the
  grid; when that cuts it below :data:`MIN_TOP_FACTOR` ``f``, the knock band is above what the
  samples can carry and every knock figure of the cycle is NaN (so is it without a speed);
* ``knock_mapo_bar``: the largest ``|band-passed pressure|`` over ``window_deg`` (0..70 deg);
* ``knock_integral_bar_deg``: the trapezoidal integral of ``|band-passed pressure|`` over the
  window, bar deg (the IMPO of Brunt et al., SAE 980896, over crank angle);
* ``knock_noise_bar``: the RMS of the band-passed pressure over ``reference_deg``
  (-50..-20 deg, compression before combustion): the noise the threshold is set against;
* ``knock_onset_deg``: the first angle in the window where ``|band-passed pressure|`` reaches
  ``max(threshold_bar, noise_factor * knock_noise_bar)`` (linear between the samples around
  it); NaN when the MAPO stays below: the cycle does not knock;
* ``knock_frequency_hz``: ``f``, the frequency the band was set from.

One numba pass over a run's rows (:func:`knock_rows`); :func:`knock_array` runs it over the
cycles of a cycle step as :func:`crankpress.process.metrics.cycle_metrics_array` does.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numba
import numpy as np

from ..engine import (
    KNOCK_GAS_CONSTANT_J_PER_KG_K,
    KNOCK_GAS_GAMMA,
    KNOCK_GAS_TEMPERATURE_K,
    EngineGeometry,
    knock_frequency_hz,
)
from .metrics import run_spans

if TYPE_CHECKING:
    from .cycle_store import CylinderCycle

__all__ = ["KnockConfig", "KNOCK_FIGURES", "N_KNOCK", "NYQUIST_SHARE", "MIN_TOP_FACTOR", "PAD_SAMPLES",
           "knock_band_hz", "knock_rows", "knock_array", "cycle_speed_deg_per_s"]

#: The knock fields of :class:`~crankpress.recording.blocks.CycleMetrics`, in the order of the
#: kernel's output columns.
KNOCK_FIGURES = ("knock_mapo_bar", "knock_integral_bar_deg", "knock_onset_deg", "knock_frequency_hz",
                 "knock_noise_bar")
#: The number of :data:`KNOCK_FIGURES`.
N_KNOCK = len(KNOCK_FIGURES)
#: The band's top stays below this share of the Nyquist frequency of the samples (the ADC's
#: and the grid's): the cubic interpolation onto the grid and the filter's bilinear warping
#: bend the response above it.
NYQUIST_SHARE = 0.8
#: The band's top must reach this many ``f`` for the gain at ``f`` to be one within 0.5 % (the
#: low-pass, forwards and backwards, passes ``1 / (1 + (f / top)^8)``: 0.996 at 2 f, 0.96 at
#: 1.5 f); below it the knock figures are NaN.
MIN_TOP_FACTOR = 2.0
#: Samples of odd extension at each end of the filtered span (``scipy.signal.sosfiltfilt``'s
#: default for four second-order sections: ``3 (2 * 4 + 1)``).
PAD_SAMPLES = 27
#: Q of the two second-order sections of a fourth-order Butterworth filter.
_BUTTER4_Q = (1.0 / (2.0 * math.cos(math.pi / 8.0)), 1.0 / (2.0 * math.cos(3.0 * math.pi / 8.0)))


@dataclass(frozen=True)
class KnockConfig:
    """Settings of the knock figures (angles local to the firing TDC, deg).

    ``band_factors``: the band's edges in multiples of the knock frequency. ``threshold_bar``
    and ``noise_factor``: the onset threshold ``max(threshold_bar, noise_factor * noise RMS)``.
    ``temperature_k``, ``gamma``, ``gas_constant_j_per_kg_k``: the burned gas of the knock
    frequency (:func:`crankpress.engine.knock_frequency_hz`).
    """

    window_deg: tuple = (0.0, 70.0)
    reference_deg: tuple = (-50.0, -20.0)
    margin_deg: float = 20.0
    band_factors: tuple = (0.5, 2.5)
    threshold_bar: float = 0.2
    noise_factor: float = 6.0
    temperature_k: float = KNOCK_GAS_TEMPERATURE_K
    gamma: float = KNOCK_GAS_GAMMA
    gas_constant_j_per_kg_k: float = KNOCK_GAS_CONSTANT_J_PER_KG_K

    def frequency_hz(self, geometry: EngineGeometry) -> float:
        """The knock frequency of ``geometry``'s bore with this burned gas, Hz."""
        return knock_frequency_hz(geometry.bore_m, self.temperature_k, self.gamma, self.gas_constant_j_per_kg_k)


@numba.njit(cache=True, nogil=True)
def _band_top_hz(f_hz, hi_factor, fs_grid_hz, fs_adc_hz):
    """The band's top, Hz: ``hi_factor f`` held below :data:`NYQUIST_SHARE` of the Nyquist of
    the grid and of the ADC (``fs_adc_hz`` <= 0: not known, the grid's alone)."""
    nyq = 0.5 * fs_grid_hz
    if fs_adc_hz > 0.0:
        nyq = min(nyq, 0.5 * fs_adc_hz)
    return min(hi_factor * f_hz, NYQUIST_SHARE * nyq)


def knock_band_hz(f_hz: float, deg_per_s: float, step_deg: float, sample_rate_hz: float,
                  config: KnockConfig | None = None) -> tuple[float, float, str]:
    """The band (low, high, Hz) of knock frequency ``f_hz`` on a grid of ``step_deg`` at
    ``deg_per_s``, from ADC samples at ``sample_rate_hz`` (<= 0: not known), and '' - or
    (NaN, NaN, the reason) when the knock band is above what the samples can carry."""
    cfg = config if config is not None else KnockConfig()
    if not deg_per_s > 0.0:
        return math.nan, math.nan, "the cycle's speed is not known"
    fs_grid = deg_per_s / step_deg
    top = float(_band_top_hz(f_hz, float(cfg.band_factors[1]), fs_grid, float(sample_rate_hz)))
    if top < MIN_TOP_FACTOR * f_hz:
        nyq = 0.5 * min(fs_grid, sample_rate_hz) if sample_rate_hz > 0 else 0.5 * fs_grid
        return math.nan, math.nan, (f"the knock frequency {f_hz / 1e3:.1f} kHz needs a Nyquist frequency of at "
                                    f"least {MIN_TOP_FACTOR * f_hz / NYQUIST_SHARE / 1e3:.1f} kHz; the samples' "
                                    f"is {nyq / 1e3:.1f} kHz (a faster ADC, or a finer grid)")
    return float(cfg.band_factors[0]) * f_hz, top, ""


@numba.njit(cache=True, nogil=True)
def _butter_sections(k_lo, k_hi, sos):
    """``sos`` (4, 6) <- high-pass (``K = tan(pi f_lo / fs)``) then low-pass (``tan(pi f_hi / fs)``)
    Butterworth of order 4 each, bilinear with prewarping, rows ``b0 b1 b2 1 a1 a2``."""
    for s in range(2):
        q = _BUTTER4_Q[s]
        k = k_lo
        norm = 1.0 / (1.0 + k / q + k * k)
        sos[s, 0], sos[s, 1], sos[s, 2] = norm, -2.0 * norm, norm
        sos[s, 3], sos[s, 4], sos[s, 5] = 1.0, 2.0 * (k * k - 1.0) * norm, (1.0 - k / q + k * k) * norm
        k = k_hi
        norm = 1.0 / (1.0 + k / q + k * k)
        b0 = k * k * norm
        sos[2 + s, 0], sos[2 + s, 1], sos[2 + s, 2] = b0, 2.0 * b0, b0
        sos[2 + s, 3], sos[2 + s, 4], sos[2 + s, 5] = 1.0, 2.0 * (k * k - 1.0) * norm, (1.0 - k / q + k * k) * norm


@numba.njit(cache=True, nogil=True)
def _steady_state(sos, zi):
    """``zi`` (n_sections, 2) <- the states of the cascade at rest under a unit constant input
    (``scipy.signal.sosfilt_zi``, transposed direct form II)."""
    scale = 1.0
    for s in range(sos.shape[0]):
        b0, b1, b2, a1, a2 = sos[s, 0], sos[s, 1], sos[s, 2], sos[s, 4], sos[s, 5]
        c1, c2 = b1 - a1 * b0, b2 - a2 * b0
        z0 = (c1 + c2) / (1.0 + a1 + a2)
        zi[s, 0] = scale * z0
        zi[s, 1] = scale * (c2 - a2 * z0)
        scale *= (b0 + b1 + b2) / (1.0 + a1 + a2)


@numba.njit(cache=True, nogil=True)
def _sosfilt4(sos, zi, y, m, reverse):
    """Filter ``y[:m]`` in place through the four sections ``sos`` from the states ``zi`` times
    the first sample of the pass, forwards or (``reverse``) backwards: the arithmetic of
    :func:`crankpress.process.iir._sosfilt_forward` (``scipy.signal.sosfilt``), unrolled for four
    sections with the states and coefficients in registers (the recursion is bound by its latency;
    the general kernel, its state in an array, costs twice as much here)."""
    j0 = m - 1 if reverse else 0
    x0 = y[j0]
    p0, p1, p2, p4, p5 = sos[0, 0], sos[0, 1], sos[0, 2], sos[0, 4], sos[0, 5]
    q0, q1, q2, q4, q5 = sos[1, 0], sos[1, 1], sos[1, 2], sos[1, 4], sos[1, 5]
    r0, r1, r2, r4, r5 = sos[2, 0], sos[2, 1], sos[2, 2], sos[2, 4], sos[2, 5]
    s0, s1, s2, s4, s5 = sos[3, 0], sos[3, 1], sos[3, 2], sos[3, 4], sos[3, 5]
    za, zb = zi[0, 0] * x0, zi[0, 1] * x0
    zc, zd = zi[1, 0] * x0, zi[1, 1] * x0
    ze, zf = zi[2, 0] * x0, zi[2, 1] * x0
    zg, zh = zi[3, 0] * x0, zi[3, 1] * x0
    for jj in range(m):
        j = m - 1 - jj if reverse else jj
        v = y[j]
        u = p0 * v + za
        za = p1 * v - p4 * u + zb
        zb = p2 * v - p5 * u
        w = q0 * u + zc
        zc = q1 * u - q4 * w + zd
        zd = q2 * u - q5 * w
        u = r0 * w + ze
        ze = r1 * w - r4 * u + zf
        zf = r2 * w - r5 * u
        w = s0 * u + zg
        zg = s1 * u - s4 * w + zh
        zh = s2 * u - s5 * w
        y[j] = w


@numba.njit(cache=True, nogil=True)
def _knock_row(theta0, step, p, deg_per_s, fs_adc, f_hz, lo_factor, hi_factor, w0, w1, r0, r1, margin,
               threshold, noise_factor, sos, zi, ext, out):
    """The :data:`KNOCK_FIGURES` of one row ``p`` on the grid ``theta0 + step k`` into ``out``."""
    for c in range(N_KNOCK):
        out[c] = np.nan
    n = p.shape[0]
    if not deg_per_s > 0.0 or not f_hz > 0.0:
        return
    fs_grid = deg_per_s / step
    top = _band_top_hz(f_hz, hi_factor, fs_grid, fs_adc)
    if top < MIN_TOP_FACTOR * f_hz:
        return
    i0 = max(int(math.ceil((min(r0, w0) - margin - theta0) / step - 1e-6)), 0)
    i1 = min(int(math.floor((max(r1, w1) + margin - theta0) / step + 1e-6)) + 1, n)
    m = i1 - i0
    pad = PAD_SAMPLES
    if m <= pad + 1:
        return
    _butter_sections(math.tan(math.pi * lo_factor * f_hz / fs_grid), math.tan(math.pi * top / fs_grid), sos)
    _steady_state(sos, zi)
    for j in range(m):  # odd extension of PAD_SAMPLES at both ends (scipy.signal.sosfiltfilt)
        ext[pad + j] = p[i0 + j]
    first, last = p[i0], p[i1 - 1]
    for j in range(pad):
        ext[pad - 1 - j] = 2.0 * first - p[i0 + j + 1]
        ext[pad + m + j] = 2.0 * last - p[i1 - 2 - j]
    me = m + 2 * pad
    _sosfilt4(sos, zi, ext, me, False)
    _sosfilt4(sos, zi, ext, me, True)
    ja = max(int(math.ceil((r0 - theta0) / step - 1e-6)), i0)
    jb = min(int(math.floor((r1 - theta0) / step + 1e-6)) + 1, i1)
    ka = max(int(math.ceil((w0 - theta0) / step - 1e-6)), i0)
    kb = min(int(math.floor((w1 - theta0) / step + 1e-6)) + 1, i1)
    if kb - ka >= 2:
        _figures_into(ext, pad - i0, ja, jb, ka, kb, theta0, step, f_hz, threshold, noise_factor, out)


@numba.njit(cache=True, nogil=True)
def _figures_into(y, off, ja, jb, ka, kb, theta0, step, f_hz, threshold, noise_factor, out):
    """MAPO, integral, onset, frequency and noise of the band-passed ``y`` (``y[off + i]``: grid point
    ``i``; reference ``ja .. jb - 1``, window ``ka .. kb - 1``) into ``out``."""
    ss = 0.0
    for j in range(ja, jb):
        ss += y[off + j] * y[off + j]
    noise = math.sqrt(ss / max(jb - ja, 1))
    integral = 0.0
    prev = abs(y[off + ka])
    mapo = prev
    for j in range(ka + 1, kb):
        a = abs(y[off + j])
        integral += 0.5 * (a + prev)
        if a > mapo:
            mapo = a
        prev = a
    if not (mapo == mapo and noise == noise):  # a NaN in the span
        return
    out[0] = mapo
    out[1] = integral * step
    out[3] = f_hz
    out[4] = noise
    level = max(threshold, noise_factor * noise)
    if mapo >= level:
        prev = abs(y[off + ka])
        if prev >= level:
            out[2] = theta0 + step * ka
            return
        for j in range(ka + 1, kb):
            a = abs(y[off + j])
            if a >= level:
                out[2] = theta0 + step * (j - 1 + (level - prev) / (a - prev))
                return
            prev = a


@numba.njit(cache=True, nogil=True)
def _knock_rows(theta0, step, p_rows, deg_per_s, fs_adc, f_hz, lo_factor, hi_factor, w0, w1, r0, r1, margin,
                threshold, noise_factor, out):
    """:func:`_knock_row` of every row of ``p_rows`` (n_rows, n) into ``out`` (n_rows, N_KNOCK)."""
    sos = np.empty((4, 6))
    zi = np.empty((4, 2))
    ext = np.empty(p_rows.shape[1] + 2 * PAD_SAMPLES)
    for r in range(p_rows.shape[0]):
        _knock_row(theta0, step, p_rows[r], deg_per_s[r], fs_adc, f_hz, lo_factor, hi_factor, w0, w1, r0, r1,
                   margin, threshold, noise_factor, sos, zi, ext, out[r])


def knock_rows(theta0_deg: float, step_deg: float, p_rows: np.ndarray, deg_per_s: np.ndarray, f_hz: float,
               sample_rate_hz: float = 0.0, config: KnockConfig | None = None) -> np.ndarray:
    """The :data:`KNOCK_FIGURES` of pressure rows on one uniform local grid, (n_rows, N_KNOCK).

    Parameters
    ----------
    theta0_deg, step_deg : float
        The grid ``theta0_deg + step_deg k`` (deg, local to the firing TDC).
    p_rows : ndarray, shape (n_rows, n)
        Pegged pressure, bar.
    deg_per_s : ndarray, shape (n_rows,)
        Each row's crank speed, deg/s (NaN: not known, the row's figures NaN).
    f_hz : float
        The knock frequency (:meth:`KnockConfig.frequency_hz`).
    sample_rate_hz : float
        Rate of the ADC samples the rows were interpolated from (<= 0: the rows are the samples).
    config : KnockConfig, optional
    """
    cfg = config if config is not None else KnockConfig()
    p = np.ascontiguousarray(p_rows, dtype=np.float64)
    if p.ndim != 2:
        raise ValueError(f"p_rows must have shape (n_rows, n), got {p.shape}")
    speed = np.ascontiguousarray(np.broadcast_to(np.asarray(deg_per_s, dtype=np.float64), (p.shape[0],)))
    out = np.empty((p.shape[0], N_KNOCK))
    if p.shape[0]:
        _knock_rows(float(theta0_deg), float(step_deg), p, speed, float(sample_rate_hz), float(f_hz),
                    *_scalars(cfg), out)
    return out


def _scalars(cfg: KnockConfig) -> tuple:
    return (float(cfg.band_factors[0]), float(cfg.band_factors[1]), float(cfg.window_deg[0]),
            float(cfg.window_deg[1]), float(cfg.reference_deg[0]), float(cfg.reference_deg[1]),
            float(cfg.margin_deg), float(cfg.threshold_bar), float(cfg.noise_factor))


def cycle_speed_deg_per_s(ccs: Sequence[CylinderCycle]) -> np.ndarray:
    """Each cylinder cycle's mean crank speed over its window, deg/s (NaN: its times not known)."""
    out = np.full(len(ccs), np.nan)
    for j, cc in enumerate(ccs):
        span_deg = float(cc.theta_local_deg[-1] - cc.theta_local_deg[0])
        dt = cc.t_end_s - cc.t_start_s
        if dt > 0.0:
            out[j] = span_deg / dt
    return out


def knock_array(ccs: Sequence[CylinderCycle], geometry: EngineGeometry, config: KnockConfig | None = None,
                runs: Sequence[tuple[int, np.ndarray]] | None = None, sample_rate_hz: float = 0.0) -> np.ndarray:
    """The knock figures of many cylinder cycles, (n_cycles, N_KNOCK) in the order of
    :data:`KNOCK_FIGURES`: one kernel call per run of cycles that :mod:`.cycles` produced
    together (``runs``: its ``CyclesOut.fine_runs``), the others one call each; each cycle's band
    from its speed (:func:`cycle_speed_deg_per_s`), the ADC's ``sample_rate_hz`` (<= 0: not known)."""
    cfg = config if config is not None else KnockConfig()
    out = np.empty((len(ccs), N_KNOCK))
    if not ccs:
        return out
    f_hz = cfg.frequency_hz(geometry)
    speed = cycle_speed_deg_per_s(ccs)
    scalars = _scalars(cfg)
    for i, j, rows in run_spans(len(ccs), runs):
        th = ccs[i].theta_local_deg
        theta0, step = float(th[0]), float(th[-1] - th[0]) / (th.shape[0] - 1)
        p = rows if rows is not None else np.ascontiguousarray(ccs[i].p_bar, dtype=np.float64)[None, :]
        _knock_rows(theta0, step, p, speed[i:j], float(sample_rate_hz), f_hz, *scalars, out[i:j])
    return out
