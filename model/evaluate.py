"""Per cycle and cylinder accuracy of a reconstructed pressure (docs/method.md section 8).

The merged trace is split back into cylinders by the 240 deg windows centred on each
firing TDC. For every cycle and cylinder: Pmax error (% of measured Pmax), error of the
crank angle of Pmax (deg; Pmax and its angle by the rule of the per-cycle figures,
:func:`crankpress.process.metrics.peak_bar`, for both traces) and the pressure MSE over
-30..+60 deg around firing TDC (bar^2). Given the
engine geometry and the measured per-cylinder traces, also the net IMEP (bar) and MFB50
(deg) of each cylinder cycle, reconstructed and measured (:func:`combustion_figures`).

Example
-------
>>> import numpy as np
>>> from crankpress.model.evaluate import cycle_errors, summarise
>>> th = np.arange(-120, 600)
>>> p = 1 + 10 * np.exp(-0.5 * ((th[None, :] % 240 + 120) % 240 - 120 - 15) ** 2 / 200)
>>> round(summarise(cycle_errors(p * 1.02, p))["pmax_err_pct"]["mean"], 6)
2.0
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, TypeVar

import numpy as np

from crankpress.conventions import CYCLE_START_DEG, FIRING_TDC_DEG
from crankpress.process.metrics import nanmean, peak_bar

if TYPE_CHECKING:
    from crankpress.engine import EngineGeometry
    from crankpress.model.estimator import EstimatorKind

__all__ = ["CycleErrors", "split_cylinders", "combustion_figures", "cycle_errors", "summarise",
           "format_table"]

#: Window of the pressure MSE, deg relative to firing TDC (inclusive).
MSE_WINDOW_DEG = (-30.0, 60.0)


@dataclass(frozen=True, eq=False)
class CycleErrors:
    """Reconstruction errors per cycle (rows) and cylinder (columns), arrays (n_cycles, n_cyl).

    The measured and reconstructed Pmax and angle of Pmax beside each other, and the
    pressure MSE around firing TDC: what :func:`summarise` turns into the accuracy figures.
    (Not :class:`crankpress.recording.blocks.CycleMetrics`, the combustion metrics of one
    measured cycle.)
    """

    pmax_meas_bar: np.ndarray
    pmax_pred_bar: np.ndarray
    theta_meas_deg: np.ndarray
    theta_pred_deg: np.ndarray
    mse_bar2: np.ndarray
    imep_meas_bar: np.ndarray | None = None
    imep_pred_bar: np.ndarray | None = None
    mfb50_meas_deg: np.ndarray | None = None
    mfb50_pred_deg: np.ndarray | None = None

    def _or_nan(self, a: np.ndarray | None) -> np.ndarray:
        return np.full(self.pmax_meas_bar.shape, np.nan) if a is None else a

    @property
    def imep_err_bar(self) -> np.ndarray:
        """``imep_pred - imep_meas``, bar (NaN where not computed)."""
        return self._or_nan(self.imep_pred_bar) - self._or_nan(self.imep_meas_bar)

    @property
    def imep_err_pct(self) -> np.ndarray:
        """``100 (imep_pred - imep_meas) / imep_meas``."""
        with np.errstate(invalid="ignore", divide="ignore"):
            return 100.0 * self.imep_err_bar / self._or_nan(self.imep_meas_bar)

    @property
    def mfb50_err_deg(self) -> np.ndarray:
        """``mfb50_pred - mfb50_meas``, deg."""
        return self._or_nan(self.mfb50_pred_deg) - self._or_nan(self.mfb50_meas_deg)

    @property
    def pmax_err_pct(self) -> np.ndarray:
        """``100 (pred - meas) / meas``."""
        return 100.0 * (self.pmax_pred_bar - self.pmax_meas_bar) / self.pmax_meas_bar

    @property
    def theta_err_deg(self) -> np.ndarray:
        """``theta_pred - theta_meas``, deg."""
        return self.theta_pred_deg - self.theta_meas_deg


def split_cylinders(p_bar: np.ndarray, theta0_deg: float = CYCLE_START_DEG, step_deg: float = 1.0,
                    firing_tdc_deg: Sequence[float] = FIRING_TDC_DEG,
                    window_deg: float = 240.0) -> tuple[np.ndarray, np.ndarray]:
    """Cut a merged trace into per-cylinder windows around each firing TDC.

    Parameters
    ----------
    p_bar : array_like, shape (n_cycles, samples_per_cycle)
        Merged pressure; sample ``i`` of cycle ``k`` at ``theta0_deg + (k spc + i) step``.
    theta0_deg : float
        Crank angle of the first sample, deg.
    step_deg : float
        Grid step, deg.
    firing_tdc_deg : sequence of float
        Firing TDC of each cylinder within the cycle, deg.
    window_deg : float
        Window width, deg (centred on the TDC).

    Returns
    -------
    windows : ndarray, shape (n_cycles, n_cyl, n_window)
        NaN where a window falls outside the record.
    local_deg : ndarray, shape (n_window,)
        Angle relative to firing TDC of each window sample, deg.
    """
    p = np.asarray(p_bar, dtype=np.float64)
    if p.ndim != 2:
        raise ValueError(f"p_bar must have shape (n_cycles, samples_per_cycle), got {p.shape}")
    n_cycles, spc = p.shape
    flat = p.ravel()
    half = int(round(0.5 * window_deg / step_deg))
    offsets = np.arange(-half, half)
    local_deg = offsets * step_deg
    out = np.full((n_cycles, len(firing_tdc_deg), offsets.size), np.nan)
    for c, tdc in enumerate(firing_tdc_deg):
        i0 = int(round((tdc - theta0_deg) / step_deg))
        i0 = i0 % spc if not 0 <= i0 < spc else i0
        idx = (np.arange(n_cycles) * spc + i0)[:, None] + offsets[None, :]
        ok = (idx >= 0) & (idx < flat.size)
        out[:, c, :][ok] = flat[idx[ok]]
    return out, local_deg


def combustion_figures(windows: np.ndarray, p_cyl_bar: np.ndarray, geometry: EngineGeometry,
                       theta0_deg: float = CYCLE_START_DEG, step_deg: float = 1.0,
                       firing_tdc_deg: Sequence[float] = FIRING_TDC_DEG) -> tuple[np.ndarray, np.ndarray]:
    """Net IMEP (bar) and MFB50 (deg) of each cylinder cycle whose window of the merged trace is ``windows``.

    Each cylinder's 720 deg cycle (local -360 .. 360 deg) is the window (from
    :func:`split_cylinders`) and, outside it, that cylinder's measured pressure of the same
    cycle row (angles taken modulo the row's 720 deg). Figures by
    :func:`crankpress.process.metrics.grid_metrics` (the processing's definitions: trapezoidal
    ``sum p dV / V_s`` over the whole cycle; MFB50 of the apparent heat release over
    -60 .. 110 deg).

    Parameters
    ----------
    windows : ndarray, shape (n_cycles, n_cyl, n_window)
        Windows of :func:`split_cylinders` (``window_deg / step_deg`` samples from ``-window_deg / 2``).
    p_cyl_bar : array_like, shape (n_cycles, samples_per_cycle, n_cyl)
        Measured pressure of each cylinder (the columns of ``windows``), bar.
    geometry : crankpress.engine.EngineGeometry
        Cylinder volume.
    theta0_deg, step_deg, firing_tdc_deg
        As :func:`split_cylinders`.

    Returns
    -------
    imep_net_bar, mfb50_deg : ndarray, shape (n_cycles, n_cyl)
    """
    from crankpress.process.metrics import FIGURES, grid_metrics

    pc = np.asarray(p_cyl_bar, dtype=np.float64)
    n_cycles, spc, n_cyl = pc.shape
    if windows.shape[:2] != (n_cycles, n_cyl):
        raise ValueError(f"windows {windows.shape[:2]} and per-cylinder traces {(n_cycles, n_cyl)} disagree")
    half = windows.shape[2] // 2
    n_local = int(round(720.0 / step_deg))
    offsets = np.arange(-n_local // 2, n_local // 2 + 1)  # local -360 .. 360 deg
    inside = np.flatnonzero((offsets >= -half) & (offsets < windows.shape[2] - half))
    imep, mfb50 = np.full((n_cycles, n_cyl), np.nan), np.full((n_cycles, n_cyl), np.nan)
    k_imep, k_mfb = FIGURES.index("imep_net_bar"), FIGURES.index("mfb50_deg")
    for c, tdc in enumerate(firing_tdc_deg):
        i0 = int(round((tdc - theta0_deg) / step_deg))
        rows = pc[:, (i0 + offsets) % spc, c]
        rows[:, inside] = windows[:, c, offsets[inside] + half]
        fig = grid_metrics(offsets[0] * step_deg, step_deg, rows, geometry)
        imep[:, c], mfb50[:, c] = fig[:, k_imep], fig[:, k_mfb]
    return imep, mfb50


def cycle_errors(p_pred_bar: np.ndarray, p_meas_bar: np.ndarray, theta0_deg: float = CYCLE_START_DEG,
                 step_deg: float = 1.0, firing_tdc_deg: Sequence[float] = FIRING_TDC_DEG, window_deg: float = 240.0,
                 *, geometry: EngineGeometry | None = None, p_cyl_meas_bar: np.ndarray | None = None) -> CycleErrors:
    """Errors of a reconstruction per cycle and cylinder (Pmax, angle of Pmax, MSE; IMEP, MFB50).

    Parameters
    ----------
    p_pred_bar, p_meas_bar : array_like, shape (n_cycles, samples_per_cycle)
        Reconstructed and measured merged pressure, bar.
    theta0_deg, step_deg, firing_tdc_deg, window_deg
        Grid, engine (the cylinders to score) and window, see :func:`split_cylinders`.
    geometry : crankpress.engine.EngineGeometry, optional
        With ``p_cyl_meas_bar``: also the net IMEP and MFB50 of the reconstruction and of the
        measurement (:func:`combustion_figures`; the two cycles differ only inside the window,
        so the IMEP error is that of the window's ``sum p dV``).
    p_cyl_meas_bar : array_like, shape (n_cycles, samples_per_cycle, n_cyl), optional
        Measured pressure of each scored cylinder (columns as ``firing_tdc_deg``), bar.
    """
    wp, local = split_cylinders(p_pred_bar, theta0_deg, step_deg, firing_tdc_deg, window_deg)
    wm, _ = split_cylinders(p_meas_bar, theta0_deg, step_deg, firing_tdc_deg, window_deg)
    # the Pmax rule of the per-cycle figures, for the measured and the reconstructed trace alike
    step = float(local[1] - local[0])
    pp, tp = peak_bar(float(local[0]), step, wp)
    pm, tm = peak_bar(float(local[0]), step, wm)
    sel = (local >= MSE_WINDOW_DEG[0]) & (local <= MSE_WINDOW_DEG[1])
    mse = np.mean((wp[..., sel] - wm[..., sel]) ** 2, axis=-1)
    if geometry is None or p_cyl_meas_bar is None:
        return CycleErrors(pm, pp, tm, tp, mse)
    im, fm = combustion_figures(wm, p_cyl_meas_bar, geometry, theta0_deg, step_deg, firing_tdc_deg)
    ip, fp = combustion_figures(wp, p_cyl_meas_bar, geometry, theta0_deg, step_deg, firing_tdc_deg)
    return CycleErrors(pm, pp, tm, tp, mse, im, ip, fm, fp)


def _stats(a: np.ndarray) -> dict[str, float]:
    a = np.asarray(a, dtype=np.float64).ravel()
    a = a[np.isfinite(a)]
    if a.size == 0:
        return {"mean": np.nan, "mean_abs": np.nan, "two_sigma": np.nan}
    return {"mean": float(a.mean()), "mean_abs": float(np.abs(a).mean()),
            "two_sigma": float(2.0 * a.std())}


def summarise(errors: CycleErrors) -> dict[str, Any]:
    """Mean (bias), mean of absolute values and 2 sigma of each figure; Pmax correlation.

    Returns
    -------
    dict
        ``{"pmax_err_pct": {...}, "theta_err_deg": {...}, "mse_bar2": {...}, "imep_err_bar": {...},
        "imep_err_pct": {...}, "mfb50_err_deg": {...}, "pmax_corr": float, "pmax_cov_pct": float,
        "n_events": int}``; ``pmax_cov_pct`` is the cycle-to-cycle COV of the *measured* Pmax
        (per cylinder, averaged); the IMEP and MFB50 figures are NaN where
        :func:`cycle_errors` did not compute them.
    """
    pm, pp = errors.pmax_meas_bar, errors.pmax_pred_bar
    ok = np.isfinite(pm) & np.isfinite(pp)
    if ok.sum() > 2 and np.std(pp[ok]) > 1e-9 * np.abs(pp[ok]).mean():
        # correlation over cycles, per cylinder, then averaged
        corrs = [np.corrcoef(pm[ok[:, c], c], pp[ok[:, c], c])[0, 1]
                 for c in range(pm.shape[1]) if ok[:, c].sum() > 2
                 and np.std(pp[ok[:, c], c]) > 1e-9 * np.abs(pp[ok[:, c], c]).mean()]
        corr = float(np.mean(corrs)) if corrs else float("nan")
    else:
        corr = float("nan")
    mean = nanmean(pm, axis=0)  # a cylinder without a measured Pmax: NaN, left out of the mean
    cov = float(nanmean(np.sqrt(nanmean((pm - mean) ** 2, axis=0)) / mean)) * 100.0
    return {
        "pmax_err_pct": _stats(errors.pmax_err_pct),
        "theta_err_deg": _stats(errors.theta_err_deg),
        "mse_bar2": _stats(errors.mse_bar2),
        "imep_err_bar": _stats(errors.imep_err_bar),
        "imep_err_pct": _stats(errors.imep_err_pct),
        "mfb50_err_deg": _stats(errors.mfb50_err_deg),
        "pmax_corr": corr,
        "pmax_cov_pct": cov,
        "n_events": int(ok.sum()),
    }


_COLUMNS = (
    ("mean abs Pmax err %", "pmax_err_pct", "mean_abs"),
    ("Pmax bias %", "pmax_err_pct", "mean"),
    ("2s Pmax %", "pmax_err_pct", "two_sigma"),
    ("mean abs theta err deg", "theta_err_deg", "mean_abs"),
    ("theta bias deg", "theta_err_deg", "mean"),
    ("2s theta deg", "theta_err_deg", "two_sigma"),
    ("MSE bar^2", "mse_bar2", "mean"),
    ("corr Pmax", "pmax_corr", None),
    ("mean abs IMEP err bar", "imep_err_bar", "mean_abs"),
    ("mean abs IMEP err %", "imep_err_pct", "mean_abs"),
    ("mean abs MFB50 err deg", "mfb50_err_deg", "mean_abs"),
)


_Key = TypeVar("_Key", bound="EstimatorKind | str")


def format_table(summaries: Mapping[_Key, Mapping[str, Any]], fmt: str = "markdown") -> str:
    """Side-by-side table of several methods.

    Parameters
    ----------
    summaries : dict
        :class:`~crankpress.model.estimator.EstimatorKind` (or a name) -> output of
        :func:`summarise`; rows are named by the kinds' labels.
    fmt : {"markdown", "text"}
    """
    from .estimator import label_of

    if fmt not in ("markdown", "text"):
        raise ValueError(f"fmt must be 'markdown' or 'text', got {fmt!r}")
    head = ["method"] + [c[0] for c in _COLUMNS]
    rows = []
    for name, s in summaries.items():
        cells = [label_of(name)]
        for _, key, sub in _COLUMNS:
            v = s.get(key, np.nan) if sub is None else s.get(key, {}).get(sub, np.nan)
            cells.append(f"{v:.3f}" if key == "pmax_corr" else f"{v:.2f}")
        rows.append(cells)
    widths = [max(len(r[i]) for r in [head] + rows) for i in range(len(head))]
    if fmt == "markdown":
        def md_line(r: list[str]) -> str:
            return "| " + " | ".join(c.ljust(w) for c, w in zip(r, widths)) + " |"

        sep = "|" + "|".join("-" * (w + 2) for w in widths) + "|"
        return "\n".join([md_line(head), sep] + [md_line(r) for r in rows])

    def line(r: list[str]) -> str:
        return "  ".join(c.rjust(w) for c, w in zip(r, widths))

    return "\n".join([line(head), "-" * len(line(head))] + [line(r) for r in rows])
