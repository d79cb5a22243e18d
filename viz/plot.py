"""Figures as PNG or SVG files with matplotlib, from plain numpy arrays (``crankpress plot``).

The only module that imports matplotlib, and only when a figure is drawn (:func:`pyplot`,
with the Agg backend: no display is needed). Like the Rerun logging of this package it
knows nothing of the stages: the front door (:mod:`crankpress.cli.plot`) reads the file
through the project's readers and hands each function here its arrays, a title and the
output path. SVG text stays text (``svg.fonttype = "none"``), so the axis labels can be
searched, and the files carry no date, so the same data give the same bytes.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

__all__ = ["FORMATS", "PlotUnavailableError", "pyplot", "calibration_figure", "speed_figure", "pressure_figure",
           "pv_figure", "cycles_figure", "reconstruction_figure", "save_figure", "heat_release_figure",
           "pressure_rise_figure", "scatter_figure"]

#: Output suffix -> matplotlib format.
FORMATS = {".png": "png", ".svg": "svg"}
#: Figure size (inches) and resolution: 800 x 450 pixels, a few tens of kB as PNG.
FIGSIZE_IN = (8.0, 4.5)
TALL_FIGSIZE_IN = (8.0, 6.0)
DPI = 100
#: Colours of a PNG's palette: line figures need few, and a palette image is a third of the size.
PNG_COLOURS = 64
#: The per-cycle figures of :func:`cycles_figure`: key -> axis label.
CYCLE_FIGURES = {"pmax_bar": "Pmax (bar)", "theta_pmax_deg": "angle of Pmax (deg after firing TDC)",
                 "imep_net_bar": "net IMEP (bar)"}


class PlotUnavailableError(RuntimeError):
    """matplotlib is not installed (the ``plot`` extra)."""


def pyplot() -> Any:
    """``matplotlib.pyplot`` on the Agg backend, with SVG text kept as text.

    Raises
    ------
    PlotUnavailableError
        matplotlib is missing: says how to install it.
    """
    try:
        import matplotlib
    except ImportError:
        raise PlotUnavailableError("matplotlib is not installed; install the plot extra: "
                                   "pip install 'crankpress[plot]' (make installs it)") from None
    matplotlib.use("Agg")
    matplotlib.rcParams["svg.fonttype"] = "none"
    matplotlib.rcParams["svg.hashsalt"] = "crankpress"
    import matplotlib.pyplot as plt

    return plt


def _figure(tall: bool = False, rows: int = 1, sharex: bool = False) -> tuple[Figure, list[Axes]]:
    plt = pyplot()
    fig, axes = plt.subplots(rows, 1, figsize=TALL_FIGSIZE_IN if tall else FIGSIZE_IN, dpi=DPI, sharex=sharex,
                             squeeze=False, layout="constrained")
    return fig, list(axes[:, 0])


def save_figure(fig: Figure, path: str | Path, fmt: str) -> None:
    """Write ``fig`` to ``path`` (any name: a temporary file) as ``fmt`` (``png``: a palette image of
    :data:`PNG_COLOURS` colours; ``svg``: text as text), then close it."""
    try:
        if fmt == "svg":
            fig.savefig(path, format="svg", metadata={"Date": None})
            return
        from PIL import Image  # matplotlib's own dependency

        fig.canvas.draw()
        rgba = np.asarray(fig.canvas.buffer_rgba())  # type: ignore[attr-defined]
        image = Image.fromarray(rgba[..., :3]).quantize(colors=PNG_COLOURS, method=Image.Quantize.MEDIANCUT,
                                                        dither=Image.Dither.NONE)
        image.save(path, format="PNG", optimize=True)
    finally:
        pyplot().close(fig)


def calibration_figure(error: np.ndarray, *, title: str, what: str = "mark") -> Figure:
    """The error of every mark (or tooth) of a calibration table, true angle minus nominal,
    against its index: in arc-seconds when every error is below 0.5 deg, else in deg."""
    error = np.asarray(error, dtype=np.float64)
    arcsec = bool(np.all(np.abs(error) < 0.5))
    y = error * 3600.0 if arcsec else error
    fig, (ax,) = _figure()
    index = np.arange(error.shape[0])
    ax.plot(index, y, lw=1.0, marker="." if error.shape[0] <= 120 else None, color="C0")
    ax.axhline(0.0, color="0.6", lw=0.8)
    ax.set_xlabel(f"{what} index (after the {'index edge' if what == 'mark' else 'gap'})")
    ax.set_ylabel(f"{what} error, true - nominal ({'arc-seconds' if arcsec else 'deg'})")
    rms = float(np.sqrt(np.mean(error ** 2))) if error.size else 0.0
    ax.set_title(title)
    ax.text(0.01, 0.97, f"RMS {rms * 3600.0:.0f} arc-seconds ({rms:.4f} deg), {error.shape[0]} {what}s",
            transform=ax.transAxes, va="top", fontsize=9)
    ax.grid(alpha=0.3)
    return fig


def speed_figure(panels: Sequence[tuple[Sequence[tuple[str, np.ndarray, np.ndarray]], str]], *, title: str) -> Figure:
    """Crank speed (rpm) against time or crank angle: one panel per ``(lines, xlabel)``, each
    line ``(label, x, rpm)``."""
    fig, axes = _figure(tall=len(panels) > 1, rows=len(panels))
    for ax, (lines, xlabel) in zip(axes, panels, strict=True):
        for label, x, rpm in lines:
            ax.plot(x, rpm, lw=0.9, label=label)
        ax.set_xlabel(xlabel)
        ax.set_ylabel("crank speed (rpm)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="upper right")
    axes[0].set_title(title)
    return fig


def pressure_figure(theta_deg: np.ndarray, traces: Mapping[str, np.ndarray], *, title: str,
                    firing_tdc_deg: Sequence[float] = ()) -> Figure:
    """Pressures (bar) against crank angle (deg): ``traces`` label -> array like ``theta_deg``;
    the firing TDCs are marked."""
    fig, (ax,) = _figure()
    for label, p in traces.items():
        ax.plot(theta_deg, p, lw=1.0, label=label)
    lo, hi = float(np.min(theta_deg)), float(np.max(theta_deg))
    for tdc in firing_tdc_deg:
        ax.axvline(tdc, color="0.75", lw=0.7, ls=":")
    ax.set_xlim(lo, hi)
    ax.set_xlabel("crank angle (deg, 0 = firing TDC of cylinder 1)")
    ax.set_ylabel("cylinder pressure (bar)")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper right")
    return fig


def pv_figure(volume_cm3: np.ndarray, pressure_bar: np.ndarray, *, label: str, title: str) -> Figure:
    """The p-V diagram of one cylinder over one cycle, log-log (pressures at or below zero left out)."""
    v = np.asarray(volume_cm3, dtype=np.float64)
    p = np.asarray(pressure_bar, dtype=np.float64)
    keep = p > 0
    fig, (ax,) = _figure()
    ax.loglog(v[keep], p[keep], lw=1.0, label=label)
    ax.set_xlabel("cylinder volume (cm³)")
    ax.set_ylabel("cylinder pressure (bar)")
    ax.set_title(title)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8, loc="upper right")
    return fig


#: Legend label of the flagged cylinder-cycles (``flagged=`` of the per-cycle figures), drawn as crosses.
FLAGGED_LABEL = "flagged (CycleFlag), left out of the statistics"


def _split_flagged(values: np.ndarray, flagged: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """``values`` with the ``flagged`` entries NaN (a line or the points of the good cycles), and the
    flagged entries alone (NaN elsewhere)."""
    if flagged is None:
        return values, np.full(values.shape, np.nan)
    flagged = np.asarray(flagged, dtype=bool)
    return np.where(flagged, np.nan, values), np.where(flagged, values, np.nan)


#: Characters of a figure title that fit one line over the axes of :data:`FIGSIZE_IN` (the default
#: title font); a longer title wraps at its commas, which constrained layout would otherwise meet by
#: shrinking the axes to a third of the figure.
TITLE_CHARS = 75
#: Legend labels longer than this (the flagged crosses', the error bar's) take a column of their own width:
#: the legend then has at most 3 columns, so that it fits over the axes (a legend wider than its axes makes
#: constrained layout squeeze them).
LONG_LABEL_CHARS = 20


def _wrapped_title(ax: Axes, title: str) -> None:
    """``ax.set_title(title)``, broken after commas into lines of at most :data:`TITLE_CHARS`."""
    lines, line = [], ""
    for part in title.split(", "):
        if line and len(line) + 2 + len(part) > TITLE_CHARS:
            lines.append(line + ",")
            line = part
        else:
            line = f"{line}, {part}" if line else part
    ax.set_title("\n".join([*lines, line]))


def _legend_columns(ax: Axes, n: int) -> int:
    """Columns of ``ax``'s legend of ``n`` lines: one per line up to 6, at most 3 with a long label."""
    _, labels = ax.get_legend_handles_labels()
    return min(n, 3 if any(len(t) > LONG_LABEL_CHARS for t in labels) else 6)


def cycles_figure(cycles: np.ndarray, figures: Mapping[str, np.ndarray], cylinders: Sequence[int], *, title: str,
                  source: str = "", bands: Mapping[str, np.ndarray] | None = None, band_label: str = "",
                  flagged: np.ndarray | None = None) -> Figure:
    """Per-cycle figures (:data:`CYCLE_FIGURES`: arrays (n_cycles, n_cylinders)) against the
    cycle number, one line per cylinder, one panel per figure. ``bands``: the same keys -> half
    widths (a prediction's 2-sigma error bar), drawn as a shaded band around each line and
    named ``band_label`` in the legend (cycles without a finite half width: no band). ``flagged``
    (n_cycles, n_cylinders) bool: those cylinder-cycles are crosses of the cylinder's colour, off
    its line (:data:`FLAGGED_LABEL`)."""
    keys = [k for k in CYCLE_FIGURES if k in figures]
    fig, axes = _figure(tall=True, rows=len(keys), sharex=True)
    for ax, key in zip(axes, keys, strict=True):
        values, marked = _split_flagged(np.asarray(figures[key], dtype=np.float64), flagged)
        half = None if bands is None or key not in bands else np.asarray(bands[key], dtype=np.float64)
        first_mark = True
        for c, cyl in enumerate(cylinders):
            (line,) = ax.plot(cycles, values[:, c], lw=0.9, marker="." if len(cycles) <= 60 else None,
                              label=f"cylinder {cyl}")
            if np.isfinite(marked[:, c]).any():
                ax.plot(cycles, marked[:, c], ls="none", marker="x", ms=4, color=line.get_color(),
                        label=FLAGGED_LABEL if first_mark else None)
                first_mark = False
            if half is not None and np.isfinite(half[:, c]).any():
                ax.fill_between(cycles, values[:, c] - half[:, c], values[:, c] + half[:, c], color=line.get_color(),
                                alpha=0.2, lw=0, label=band_label if c == 0 and band_label else None)
        ax.set_ylabel(CYCLE_FIGURES[key], fontsize=9)
        ax.grid(alpha=0.3)
    _wrapped_title(axes[0], title)
    axes[0].legend(fontsize=8, loc="best", ncol=_legend_columns(axes[0], len(cylinders)))
    axes[-1].set_xlabel(f"engine cycle{f' ({source})' if source else ''}")
    return fig


def reconstruction_figure(theta_deg: np.ndarray, measured_bar: np.ndarray, reconstructed_bar: np.ndarray, *,
                          cycles: np.ndarray, pmax_err_pct: np.ndarray, cylinders: Sequence[int], shown_cycle: int,
                          model: str, title: str) -> Figure:
    """The reconstructed merged pressure over the measured one for one cycle (top) and the
    Pmax error (%) of every cycle, per cylinder (bottom; the shown cycle marked)."""
    fig, (top, bottom) = _figure(tall=True, rows=2)
    top.plot(theta_deg, measured_bar, lw=1.2, color="0.2", label="measured")
    top.plot(theta_deg, reconstructed_bar, lw=1.0, color="C3", ls="--", label=f"reconstructed ({model})")
    top.set_xlim(float(np.min(theta_deg)), float(np.max(theta_deg)))
    top.set_xlabel(f"crank angle (deg, 0 = firing TDC of cylinder 1), cycle {shown_cycle}")
    top.set_ylabel("merged pressure (bar)")
    _wrapped_title(top, title)
    top.grid(alpha=0.3)
    top.legend(fontsize=8, loc="upper right")
    err = np.asarray(pmax_err_pct, dtype=np.float64)
    for c, cyl in enumerate(cylinders):
        bottom.plot(cycles, err[:, c], lw=0.9, marker="." if len(cycles) <= 60 else None, label=f"cylinder {cyl}")
    bottom.axhline(0.0, color="0.6", lw=0.8)
    bottom.axvline(shown_cycle, color="0.75", lw=0.8, ls=":")
    bottom.set_xlabel("engine cycle")
    bottom.set_ylabel("Pmax error (%)")
    finite = err[np.isfinite(err)]
    if finite.size:
        bottom.text(0.01, 0.95, f"mean |Pmax error| {float(np.mean(np.abs(finite))):.2f} %",
                    transform=bottom.transAxes, va="top", fontsize=9)
    bottom.grid(alpha=0.3)
    bottom.legend(fontsize=8, loc="upper right", ncol=min(len(cylinders), 6))
    return fig


#: The x axis of the figures over a cylinder's own crank angle.
LOCAL_ANGLE_LABEL = "crank angle (deg after the cylinder's firing TDC)"


def heat_release_figure(lines: Sequence[tuple[str, np.ndarray, np.ndarray, np.ndarray]], *, title: str,
                        window_deg: tuple[float, float]) -> Figure:
    """The net apparent heat release, cumulative (J, top) and its rate dQ/dtheta (J/deg, bottom),
    against the cylinder's crank angle over ``window_deg``: one line per ``(label, theta_deg, q_cum_j,
    dq_j_deg)``."""
    fig, (top, bottom) = _figure(tall=True, rows=2, sharex=True)
    for label, theta, q, dq in lines:
        (line,) = top.plot(theta, q, lw=1.0, label=label)
        bottom.plot(theta, dq, lw=0.9, color=line.get_color())
    for ax in (top, bottom):
        ax.axhline(0.0, color="0.6", lw=0.8)
        ax.grid(alpha=0.3)
    top.set_xlim(*window_deg)
    top.set_ylabel("heat release, net (J)")
    bottom.set_ylabel("heat release rate (J/deg)")
    bottom.set_xlabel(LOCAL_ANGLE_LABEL)
    _wrapped_title(top, title)
    top.legend(fontsize=8, loc="upper left")
    return fig


def pressure_rise_figure(lines: Sequence[tuple[str, np.ndarray, np.ndarray]], *, title: str,
                         window_deg: tuple[float, float]) -> Figure:
    """The pressure rise rate dp/dtheta (bar/deg) against the cylinder's crank angle over
    ``window_deg``: one line per ``(label, theta_deg, dp_bar_deg)``; the largest rise of each marked."""
    fig, (ax,) = _figure()
    for label, theta, dp in lines:
        (line,) = ax.plot(theta, dp, lw=1.0, label=label)
        inside = (theta >= window_deg[0]) & (theta <= window_deg[1]) & np.isfinite(dp)
        if inside.any():
            i = int(np.argmax(np.where(inside, dp, -np.inf)))
            ax.plot([theta[i]], [dp[i]], marker="o", ms=4, color=line.get_color())
    ax.axhline(0.0, color="0.6", lw=0.8)
    ax.set_xlim(*window_deg)
    ax.set_xlabel(LOCAL_ANGLE_LABEL)
    ax.set_ylabel("pressure rise rate dp/dθ (bar/deg)")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper right")
    return fig


def scatter_figure(figures: Mapping[str, np.ndarray], cylinders: Sequence[int], *, title: str,
                   flagged: np.ndarray | None = None) -> Figure:
    """Per-cycle scatters, one colour per cylinder: Pmax against its angle (left) and net IMEP
    against MFB50 (right); ``figures``: ``pmax_bar``, ``theta_pmax_deg``, ``imep_net_bar``,
    ``mfb50_deg`` -> (n_cycles, n_cylinders); ``flagged`` (the same shape, bool): those
    cylinder-cycles are crosses of the cylinder's colour (:data:`FLAGGED_LABEL`)."""
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=FIGSIZE_IN, dpi=DPI, layout="constrained")
    pairs = (("theta_pmax_deg", "pmax_bar", "angle of Pmax (deg after firing TDC)", "Pmax (bar)"),
             ("mfb50_deg", "imep_net_bar", "MFB50 (deg after firing TDC)", "net IMEP (bar)"))
    for ax, (xk, yk, xlabel, ylabel) in zip(axes, pairs, strict=True):
        x, y = np.asarray(figures[xk], dtype=np.float64), np.asarray(figures[yk], dtype=np.float64)
        (x, xm), (y, ym) = _split_flagged(x, flagged), _split_flagged(y, flagged)
        first_mark = True
        for c, cyl in enumerate(cylinders):
            (pts,) = ax.plot(x[:, c], y[:, c], ls="none", marker="o", ms=3, alpha=0.8, label=f"cylinder {cyl}")
            if np.isfinite(ym[:, c]).any():
                ax.plot(xm[:, c], ym[:, c], ls="none", marker="x", ms=4, color=pts.get_color(),
                        label=FLAGGED_LABEL if first_mark else None)
                first_mark = False
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8, loc="best")
    fig.suptitle(title, fontsize=10)
    return fig
