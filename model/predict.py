"""Write a model's reconstructed pressure into a derived recording (``crankpress predict``)."""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .. import __version__
from ..conventions import CYCLE_DEG
from ..plausibility import PRESSURE_LIMIT_BAR
from ..process.metrics import COMBUSTION_FIELDS, FIGURES, combustion_classes, nanmean
from ..recording import blocks as B
from ..recording.info import (
    EVENTS_TOPIC,
    IMPLAUSIBLE_KIND,
    OUTSIDE_VALIDITY_KIND,
    PREDICTED_CYCLES_TOPIC,
    PREDICTED_MERGED_TOPIC,
)
from ..recording.recorder import Recorder
from .estimator import label_of
from .evaluate import cycle_errors, cycle_figures, split_cylinders
from .ragd import RagdEstimator
from .workflow import Bundle, EstimatorKey, cycle_theta0_deg, input_arrays, load_bundle

if TYPE_CHECKING:
    from ..engine_description import EngineDescription
    from ..process.dataset import CycleSet

#: Topic and kind of the Marker of a cycle outside the model's validity range (defined with the
#: recording's other names in crankpress.recording.info, where the exported table reads them).
OUTSIDE_KIND = OUTSIDE_VALIDITY_KIND
#: :data:`IMPLAUSIBLE_KIND` (crankpress.recording.info, where the exported table reads it): the kind of the
#: Marker of a cycle whose reconstruction is not a possible pressure (its trace and figures are written as NaN).
#: The pressures a reconstruction can have, bar. No cylinder-pressure sensor measures above
#: :data:`~crankpress.plausibility.PRESSURE_LIMIT_BAR` (500 bar, the largest ranges; heavy
#: diesels peak at 250-300 bar), the limit imports check recorded pressure against. The merged trace is
#: absolute, but a reconstruction carries the model's error: the closed loop's start from zero
#: delay lines dips to -1.5 bar on a cycle of 15 bar, which `evaluate` scores as an error;
#: 50 bar below vacuum (10 % of the largest sensor range) is past any fitted model's error.
#: A sample outside, or one not finite, is no pressure.
PLAUSIBLE_PRESSURE_BAR = (-50.0, PRESSURE_LIMIT_BAR)


class ImplausibleReconstruction(ValueError):
    """A model's reconstruction of every cycle of a recording is no possible pressure."""


def implausible_cycles(pred_bar: np.ndarray) -> tuple[np.ndarray, list[str]]:
    """Which reconstructed cycles (rows of ``pred_bar``) hold a sample that is not finite or
    lies outside :data:`PLAUSIBLE_PRESSURE_BAR`, and one sentence per such cycle."""
    lo, hi = PLAUSIBLE_PRESSURE_BAR
    finite = np.isfinite(pred_bar)
    safe = np.where(finite, pred_bar, 0.0)
    bad = ~finite.all(axis=1) | (safe < lo).any(axis=1) | (safe > hi).any(axis=1)
    details = []
    for i in np.flatnonzero(bad):
        row = pred_bar[i]
        worst = "non-finite samples" if not finite[i].all() else \
            f"from {float(row.min()):.4g} to {float(row.max()):.4g} bar"
        details.append(f"reconstruction {worst}, outside the plausible {lo:g}..{hi:g} bar")
    return bad, details


def input_flags(processed_path: str | Path, cs: CycleSet) -> np.ndarray:
    """The :class:`~crankpress.recording.blocks.CycleFlag` bits a reconstruction of each cylinder cycle of
    ``cs`` (rows: cycles, columns: :attr:`~crankpress.process.dataset.CycleSet.cylinders`) carries from its
    input, the processed recording ``processed_path``: the measured cycle's ``flags`` (``/derived/cycles``)
    and ``MISFIRE`` where the crank kinematics rated that firing a misfire (``/derived/misfire``; a file
    processed without kinematics, or before the misfire stage, has none). Shape (n, n_cylinders), int64."""
    from ..recording.reader import open_recording

    out = np.zeros((len(cs), len(cs.cylinders)), dtype=np.int64)
    row = {int(k): i for i, k in enumerate(cs.cycles)}
    col = {int(c): j for j, c in enumerate(cs.cylinders)}
    for _, _, b in open_recording(processed_path).iter_messages(["/derived/cycles", "/derived/misfire"]):
        if not isinstance(b, (B.CycleMetrics, B.MisfireCheck)):
            continue
        i, j = row.get(int(b.cycle)), col.get(int(b.cylinder))
        if i is None or j is None:
            continue
        if isinstance(b, B.CycleMetrics):
            out[i, j] |= int(b.flags)
        elif b.misfire == B.MisfireClass.MISFIRE:
            out[i, j] |= int(B.CycleFlag.MISFIRE)
    return out


def outside_markers(bundle: Bundle, cs: CycleSet) -> tuple[np.ndarray, list[B.Marker], list[str]]:
    """Which cycles of ``cs`` lie outside the model's validity range
    (:func:`crankpress.model.multi.outside_range`; a boolean per cycle), a Marker per such cycle,
    and the reasons.

    ``kind`` :data:`OUTSIDE_KIND`, ``topic`` ``/model/cycles``, ``extra``: ``cycle`` (the
    engine cycle number) and ``speed_rpm`` (its mean speed), both as text.
    """
    from .multi import cycle_speed_rpm, outside_range, validity_of

    flags, reasons = outside_range(validity_of(bundle), cs)
    rpm = cycle_speed_rpm(cs)
    detail = "; ".join(reasons)
    markers = [B.Marker(float(cs.time_s[i]) if cs.time_s is not None else 0.0, OUTSIDE_KIND, detail,
                        PREDICTED_CYCLES_TOPIC, {"cycle": str(int(cs.cycles[i])), "speed_rpm": f"{rpm[i]:.1f}"})
               for i in np.flatnonzero(flags)]
    return flags, markers, reasons


def predicted_blocks(bundle: Bundle, cs: CycleSet, method: EstimatorKey | None = None, *,
                     pred: np.ndarray | None = None, band: dict[str, np.ndarray] | None = None,
                     flags: np.ndarray | None = None) -> Iterator[tuple[str, B.MergedPressure | B.CycleMetrics]]:
    """Blocks of the reconstruction by the estimator ``method`` (None: the bundle's default
    model): MergedPressure per cycle and CycleMetrics per cylinder, whose ``source`` is its label.

    Yields ``(topic, block)``; the measured merged trace is written beside it. The
    CycleMetrics hold Pmax, its angle, the net IMEP, MFB50 and the combustion figures
    (:data:`crankpress.process.metrics.COMBUSTION_FIELDS`, the combustion class) of the reconstruction
    (each cylinder's cycle completed outside its window by its measured pressure, see
    :func:`crankpress.model.evaluate.cycle_figures`); the other figures are NaN. A cycle
    whose reconstruction is no possible pressure (:func:`implausible_cycles`) has its trace
    and figures NaN. ``pred``: the reconstruction, if computed already. The CycleMetrics carry
    the error bar (:data:`crankpress.model.uncertainty.BAND_FIELDS`): ``band``, or computed by
    :func:`crankpress.model.uncertainty.band_of` (NaN for a model without a calibration).

    ``flags`` (n, n_cylinders): the :class:`~crankpress.recording.blocks.CycleFlag` bits each cylinder
    cycle carries from its input (:func:`input_flags`; None: none); an implausible cycle adds
    ``IMPLAUSIBLE_RECONSTRUCTION``. They are the CycleMetrics' ``flags``.
    """
    from .uncertainty import BAND_FIELDS, band_of

    method = bundle.default if method is None else method
    if pred is None:
        pred = bundle.estimators[method].predict(input_arrays(cs, bundle.inputs))
    nan = float("nan")
    bad, _ = implausible_cycles(pred)
    pred = np.where(bad[:, None], np.nan, pred)
    m = cycle_errors(np.where(bad[:, None], 0.0, pred), cs.merged_bar, theta0_deg=cycle_theta0_deg(cs),
                     step_deg=cs.step_deg,
                     firing_tdc_deg=cs.firing_tdc_deg, window_deg=cs.owner_window_deg,
                     geometry=cs.engine.corrected_geometry(), p_cyl_meas_bar=cs.pressure_bar)
    times = cs.time_s
    if times is None:
        raise ValueError("the cycles carry no times (time_s); process the recording again")
    assert m.imep_pred_bar is not None and m.mfb50_pred_deg is not None  # computed: the geometry is given
    for a in (m.pmax_pred_bar, m.theta_pred_deg, m.imep_pred_bar, m.mfb50_pred_deg):
        a[bad] = np.nan
    if band is None:
        band = band_of(bundle, method, cs, m) or {f: np.full(m.pmax_pred_bar.shape, nan) for f in BAND_FIELDS.values()}
    hp, ht, hi = (band[BAND_FIELDS[f]] for f in ("pmax_pct", "theta_deg", "imep_pct"))
    # the combustion figures of the reconstruction: the processing's kernel, each cycle at its mean speed
    windows, _ = split_cylinders(np.where(bad[:, None], 0.0, pred), cycle_theta0_deg(cs), cs.step_deg,
                                 cs.firing_tdc_deg, cs.owner_window_deg)
    fig = cycle_figures(windows, cs.pressure_bar, cs.engine.corrected_geometry(), cycle_theta0_deg(cs), cs.step_deg,
                        cs.firing_tdc_deg, speed_rpm=np.asarray(nanmean(cs.omega_rad_s, axis=1)) * 30.0 / np.pi)
    fig[bad] = nan
    comb = {f: fig[..., FIGURES.index(f)] for f in COMBUSTION_FIELDS}
    classes = np.stack([combustion_classes(fig[:, c], [cyl] * len(cs))[0] for c, cyl in enumerate(cs.cylinders)],
                       axis=1)
    cycle_flags = np.zeros(m.pmax_pred_bar.shape, dtype=np.int64) if flags is None else np.asarray(flags, np.int64)
    cycle_flags = cycle_flags | np.where(bad[:, None], int(B.CycleFlag.IMPLAUSIBLE_RECONSTRUCTION), 0)
    for i, k in enumerate(cs.cycles):
        t0 = float(times[i])
        theta0 = float(cs.theta_deg[i, 0])
        yield PREDICTED_MERGED_TOPIC, B.MergedPressure(int(k), theta0, cs.step_deg, pred[i].astype(np.float64), t0)
        yield "/derived/merged", B.MergedPressure(int(k), theta0, cs.step_deg, cs.merged_bar[i], t0)
        for c in range(m.pmax_pred_bar.shape[1]):
            tdc = CYCLE_DEG * int(k) + cs.firing_tdc_deg[c]
            yield PREDICTED_CYCLES_TOPIC, B.CycleMetrics(
                cycle=int(k), cylinder=cs.cylinders[c], firing_tdc_deg=tdc, pmax_bar=float(m.pmax_pred_bar[i, c]),
                theta_pmax_deg=float(m.theta_pred_deg[i, c]), imep_net_bar=float(m.imep_pred_bar[i, c]),
                imep_gross_bar=nan, pmep_bar=nan, mfb10_deg=nan, mfb50_deg=float(m.mfb50_pred_deg[i, c]),
                mfb90_deg=nan, time_s=t0, source=label_of(method), pmax_band_bar=float(hp[i, c]),
                theta_pmax_band_deg=float(ht[i, c]), imep_net_band_bar=float(hi[i, c]), flags=int(cycle_flags[i, c]),
                **_combustion_kwargs(comb, classes, i, c))


def _combustion_kwargs(comb: dict[str, np.ndarray], classes: np.ndarray, i: int, c: int) -> dict[str, Any]:
    """The combustion fields of CycleMetrics for cycle row ``i``, cylinder column ``c``."""
    return {**{f: float(v[i, c]) for f, v in comb.items()}, "combustion": int(classes[i, c])}


@dataclass(frozen=True)
class PredictionSummary:
    """What :func:`write_predictions` wrote: cycles, those outside the model's validity range
    (speed, load, engine) and those whose reconstruction is no possible pressure; the cylinder
    cycles the crank kinematics rated a misfire, and those whose measured figures carry a
    :class:`~crankpress.recording.blocks.CycleFlag` (:func:`input_flags`)."""

    cycles: int
    outside_validity: int
    implausible: int
    wide_band: int = 0  # cycles whose 2-sigma band of Pmax is wider than the limit (uncertainty.wide_cycles)
    misfires: int = 0  # cylinder cycles flagged MISFIRE (the crank kinematics' misfire check)
    flagged_inputs: int = 0  # cylinder cycles whose measured figures carry a CycleFlag of the processing
    unmapped: int = 0  # cycles between the trained points whose band has no map term (:func:`unmapped_cycles`)
    untrained_cylinders: Sequence[int] = ()  # indicated cylinders the model never learned, written without a band


def write_predictions(model_path: str | Path, processed_path: str | Path, out_path: str | Path, *,
                      overwrite: bool = False, engine: tuple[EngineDescription, str] | None = None,
                      warn: Callable[[str], None] | None = None, max_band_pct: float | None = None,
                      method: str | None = None) -> PredictionSummary:
    """Reconstruct every cycle of a processed recording into a new MCAP.

    ``method``: the estimator written, as ``--method`` spells it (:meth:`Bundle.method`; None:
    the model's default, :attr:`Bundle.default`); the ``prediction`` metadata names it
    (``method``, its label) and ``best_epoch`` is its network's chosen epoch (None for an
    estimator that is no network).

    Cycles outside the model's validity range (speed, load, another engine or crank signal)
    get a Marker on ``/events`` (:func:`outside_markers`), counted in the ``prediction``
    metadata as ``outside_validity_cycles`` (the reasons under ``outside_validity``);
    ``warn(text)`` is called with each reason. A cycle whose reconstruction is no possible
    pressure (:func:`implausible_cycles`) is written NaN (trace and figures) with a Marker of
    kind :data:`IMPLAUSIBLE_KIND`, counted as ``implausible_cycles``; when that is every
    cycle nothing is written (:class:`ImplausibleReconstruction`).

    Each reconstructed cylinder cycle's ``flags`` carry its input's (:func:`input_flags`: the measured
    cycle's CycleFlag bits, ``MISFIRE`` where the crank kinematics rated the firing a misfire) and
    ``IMPLAUSIBLE_RECONSTRUCTION``; the ``prediction`` metadata counts the cylinder cycles flagged
    ``MISFIRE`` (``misfire_cylinder_cycles``) and those with a flag of the processing
    (``flagged_input_cylinder_cycles``).

    Each cylinder cycle carries its error bar (:func:`predicted_blocks`); the ``prediction``
    metadata's ``band`` says where it comes from (:func:`band_metadata`). Cycles whose 2-sigma
    band of Pmax is wider than ``max_band_pct`` % of Pmax (default
    :data:`~crankpress.model.uncertainty.MAX_BAND_PCT`) are counted (``band.wide_cycles``,
    :attr:`PredictionSummary.wide_band`) and ``warn`` is called once with how many.

    ``engine`` = ``(EngineDescription, provenance note)`` overrides the recording's engine
    (e.g. an ``--engine`` file); the output stores the engine used and the note.

    ``out_path`` is written atomically and must be neither input (:mod:`crankpress.recording.output`).
    """
    from ..process.dataset import load_cycles
    from ..recording.output import OutputKind, check_output

    check_output(out_path, inputs=(model_path, processed_path), overwrite=overwrite, what=OutputKind.RECORDING)

    bundle = load_bundle(model_path)
    key = bundle.method(method, what=f"the model {model_path}")
    est = bundle.estimators[key]
    cs = load_cycles(processed_path)
    if engine is not None:
        cs = cs.with_engine(*engine)
    from .multi import grid_difference

    if (grid := grid_difference(bundle, cs)) is not None:
        raise ValueError(f"{model_path}, {processed_path}: {grid}")
    meta = {k: v for k, v in cs.metadata.items() if k in ("source", "engine", "test_point", "provenance")}
    best_epoch = est.model.info.get("best_epoch") if isinstance(est, RagdEstimator) and est.model else None
    meta["prediction"] = {"model": Path(model_path).name, "recording": Path(processed_path).name,
                          "inputs": list(bundle.inputs), "method": label_of(key), "best_epoch": best_epoch,
                          "crankpress": __version__}
    pred = est.predict(input_arrays(cs, bundle.inputs))
    bad, details = implausible_cycles(pred)
    outside, markers, reasons = outside_markers(bundle, cs)
    for r in reasons:
        if warn is not None:
            warn(r)
    if len(cs) and bad.all():
        raise ImplausibleReconstruction(
            f"{model_path}: its reconstruction of every cycle of {processed_path} is no possible pressure (cycle "
            f"{int(cs.cycles[0])}: {details[0]}); nothing written: the model does not fit this recording"
            + (" (see the warning)" if reasons else "") + " or is damaged; retrain the model or restore its files")
    if bad.any() and warn is not None:
        warn(f"{int(bad.sum())} of {len(cs)} cycles have a reconstruction outside the plausible "
             f"{PLAUSIBLE_PRESSURE_BAR[0]:g}..{PLAUSIBLE_PRESSURE_BAR[1]:g} bar (e.g. cycle "
             f"{int(cs.cycles[np.flatnonzero(bad)[0]])}: {details[0]}); written as NaN with {IMPLAUSIBLE_KIND} markers")
    meta["prediction"]["outside_validity_cycles"] = len(markers)
    meta["prediction"]["outside_validity"] = reasons
    meta["prediction"]["implausible_cycles"] = int(bad.sum())
    flags = input_flags(processed_path, cs)
    n_misfires = int((flags & int(B.CycleFlag.MISFIRE) != 0).sum())
    n_flagged = int((flags & ~int(B.CycleFlag.MISFIRE) != 0).sum())
    meta["prediction"]["misfire_cylinder_cycles"] = n_misfires
    meta["prediction"]["flagged_input_cylinder_cycles"] = n_flagged
    by_cycle: dict[int, list[B.Marker]] = {}
    for mk in markers:
        by_cycle.setdefault(int(mk.extra["cycle"]), []).append(mk)
    times = cs.time_s if cs.time_s is not None else np.zeros(len(cs))
    for i, text in zip(np.flatnonzero(bad), details, strict=True):
        k = int(cs.cycles[i])
        by_cycle.setdefault(k, []).append(B.Marker(float(times[i]), IMPLAUSIBLE_KIND, text, PREDICTED_CYCLES_TOPIC,
                                                   {"cycle": str(k)}))
    from .multi import untrained_cylinders, untrained_text

    untrained = untrained_cylinders(bundle.provenance, cs)
    meta["prediction"]["untrained_cylinders"] = untrained
    if untrained and warn is not None:
        warn(untrained_text(bundle.provenance, cs) or "")
    blank_cols = np.isin(np.asarray(cs.cylinders, dtype=int), untrained)
    try:
        band, wide, meta["prediction"]["band"] = _band(bundle, key, cs, pred, max_band_pct, outside, blank_cols)
    except ValueError as exc:  # a damaged calibration or map term: name the model file
        raise ValueError(f"{model_path}: {exc}") from None
    if wide.any() and warn is not None:
        warn(_wide_warning(meta["prediction"]["band"], wide, len(cs)))
    if band is not None and outside.any() and warn is not None:
        from ..wording import plural

        warn(f"{int(outside.sum())} of {plural(len(cs), 'cycle')} outside the model's validity range are written "
             "without an error bar: it is calibrated on the trained points and between them, not beyond")
    unmapped = unmapped_cycles(bundle, key, cs, outside) if band is not None else np.zeros(len(cs), dtype=bool)
    meta["prediction"]["band"]["unmapped_cycles"] = int(unmapped.sum())
    if unmapped.any() and warn is not None:
        warn(_unmapped_warning(bundle, key, model_path, int(unmapped.sum()), len(cs)))
    with Recorder(out_path, meta, overwrite=overwrite, inputs=(model_path, processed_path)) as rec:
        for topic, block in predicted_blocks(bundle, cs, key, pred=pred, band=band, flags=flags):
            if topic == PREDICTED_MERGED_TOPIC:
                for mk in by_cycle.get(block.cycle, ()):
                    rec.write(mk, EVENTS_TOPIC)
            rec.write(block, topic)
    return PredictionSummary(len(cs), len(markers), int(bad.sum()), int(wide.sum()), n_misfires, n_flagged,
                             int(unmapped.sum()), untrained)


#: How the warning of cycles between trained points without a map term (``write_predictions``' ``warn``) begins.
UNMAPPED_WARNING = "the error bar holds no error between the trained points"


def unmapped_cycles(bundle: Bundle, method: EstimatorKey, cs: CycleSet, outside: np.ndarray) -> np.ndarray:
    """Which cycles of ``cs`` (a boolean per cycle) lie inside the model's validity range but at none of its
    trained points, when the model has no map term (``provenance.map_uncertainty``; the map check writes it
    from three trained points): their band is the trained points' cycle-to-cycle error alone, which holds no
    bias between the points (docs/model.md, "The error bar"). At a trained point means the cycle's mean speed
    within :data:`~crankpress.model.multi.SPEED_MARGIN` of the point's and the recording's load within
    :func:`~crankpress.model.multi.load_margin_nm` of its (a load not known: the speed alone),
    the margins of the validity range itself. A model of one point, or with a map term: none."""
    from .multi import SPEED_MARGIN, cycle_speed_rpm, load_margin_nm, recording_load_nm
    from .uncertainty import MAP_KEY, sigma_of

    none = np.zeros(len(cs), dtype=bool)
    cal = sigma_of(bundle.provenance, label_of(method))
    if bundle.provenance.get(MAP_KEY) is not None or cal is None or len(cal.get("points") or ()) < 2:
        return none
    points = cal["points"]
    rpm, load = cycle_speed_rpm(cs), recording_load_nm(cs)
    loads = [abs(float(p["load_nm"])) for p in points if p["load_nm"] is not None]
    margin = load_margin_nm(loads) if loads else 0.0
    at = none.copy()
    for p in points:
        same_load = load is None or p["load_nm"] is None or abs(load - float(p["load_nm"])) <= margin
        if same_load:
            at |= np.abs(rpm - float(p["speed_rpm"])) <= SPEED_MARGIN * float(p["speed_rpm"])
    return ~at & ~np.asarray(outside, dtype=bool)


def _unmapped_warning(bundle: Bundle, method: EstimatorKey, model_path: str | Path, k: int, n: int) -> str:
    """One line: how many cycles lie between the trained points with a band that has no map term, and what to do."""
    from ..wording import plural
    from .uncertainty import sigma_of

    cal = sigma_of(bundle.provenance, label_of(method)) or {}
    m = len(cal.get("points") or ())
    return (f"{UNMAPPED_WARNING} on {k} of {plural(n, 'cycle')}, which lie between the model's {m} trained points, "
            f"at none of them: with {m} points no error between them can be estimated (leave one point out needs 3), "
            "so their band is the trained points' cycle-to-cycle error alone and can be far too narrow there; train "
            f"on three or more points (`crankpress model-info --model {Path(model_path).name}` says where to measure "
            "next)")


def _band(bundle: Bundle, method: EstimatorKey, cs: CycleSet, pred: np.ndarray, max_band_pct: float | None,
          outside: np.ndarray, untrained: np.ndarray | None = None
          ) -> tuple[dict[str, np.ndarray] | None, np.ndarray, dict[str, Any]]:
    """The error bar of ``method``'s reconstruction ``pred`` of ``cs``: its half widths (None without a
    calibration; NaN on implausible cycles, on those ``outside`` the validity range, where validation
    cycles say nothing of the error, and in the ``untrained`` cylinder columns, a boolean per column:
    cylinders the model never learned, :func:`~crankpress.model.multi.untrained_cylinders`), which cycles
    are wider than the limit, and :func:`band_metadata`."""
    from .uncertainty import BAND_FIELDS, MAX_BAND_PCT, band_of, wide_cycles

    limit = MAX_BAND_PCT if max_band_pct is None else float(max_band_pct)
    bad, _ = implausible_cycles(pred)
    m = cycle_errors(np.where(bad[:, None], 0.0, pred), cs.merged_bar, theta0_deg=cycle_theta0_deg(cs),
                     step_deg=cs.step_deg, firing_tdc_deg=cs.firing_tdc_deg, window_deg=cs.owner_window_deg,
                     geometry=cs.engine.corrected_geometry(), p_cyl_meas_bar=cs.pressure_bar)
    band = band_of(bundle, method, cs, m)
    if band is not None:
        blank = (bad | outside)[:, None]
        if untrained is not None:
            blank = blank | np.asarray(untrained, dtype=bool)[None, :]
        band = {f: np.where(blank, np.nan, v) for f, v in band.items()}
        wide = wide_cycles(band[BAND_FIELDS["pmax_pct"]], m.pmax_pred_bar, limit)
    else:
        wide = np.zeros(len(cs), dtype=bool)
    doc = band_metadata(bundle, method, limit, int(wide.sum()))
    doc["outside_cycles"] = int(outside.sum()) if band is not None else 0
    return band, wide, doc


def band_metadata(bundle: Bundle, method: EstimatorKey, max_band_pct: float, wide: int) -> dict[str, Any]:
    """The ``prediction.band`` metadata: ``format``, ``source`` (``"validation cycles"``, or ``"none"``
    for a model trained without the calibration), ``method``, ``cycles`` (validation cycles),
    ``confidence``, ``sigma`` (the calibrated 1-sigmas, pooled over the trained points),
    ``per_point`` (whether the cycle term is interpolated between the trained points' own sigmas),
    ``map_term`` (whether the model's map term adds to them), ``sigmas`` (the band's half width in
    sigmas), ``max_band_pct`` and ``wide_cycles`` (:func:`write_predictions` adds ``outside_cycles``: those
    outside the validity range, written without a band)."""
    from .uncertainty import BAND_SIGMAS, CONFIDENCE, COVERAGE, FIGURES, FORMAT, MAP_KEY, UNCERTAINTY_KEY, sigma_of

    cal = sigma_of(bundle.provenance, label_of(method))
    written = (bundle.provenance.get(UNCERTAINTY_KEY) or {}).get("format")  # 1: the chi-square bound of CONFIDENCE
    return {"format": FORMAT, "source": "validation cycles" if cal is not None else "none",
            "method": label_of(method), "cycles": cal["cycles"] if cal is not None else 0,
            "confidence": CONFIDENCE if written == 1 else COVERAGE,
            "sigma": {f: cal[f] for f in FIGURES} if cal is not None else None,
            "per_point": cal is not None and "points" in cal,
            "map_term": bundle.provenance.get(MAP_KEY) is not None, "sigmas": BAND_SIGMAS,
            "max_band_pct": max_band_pct, "wide_cycles": wide}


#: How the warning of cycles with a wide band (``write_predictions``' ``warn``) begins.
WIDE_BAND_WARNING = "the 2-sigma band of Pmax is wider than"


def _wide_warning(doc: dict[str, Any], wide: np.ndarray, n: int) -> str:
    """One line: how many cycles have a 2-sigma band of Pmax wider than the limit."""
    from ..wording import plural

    return (f"{WIDE_BAND_WARNING} {doc['max_band_pct']:g} % of Pmax on {int(wide.sum())} of {plural(n, 'cycle')} "
            f"({doc['method']}: 1 sigma {doc['sigma']['pmax_pct']:.2g} % on {plural(doc['cycles'], 'validation cycle')}"
            + (", with the map term" if doc["map_term"] else "") + "); their Pmax is not known to that accuracy: "
            "train on a recording nearer this point, or give --max-band-pct")


def reconstruct(model_path: str | Path, derived_blocks: Iterable[Any], *, metadata: dict[str, Any] | None = None,
                engine: EngineDescription | None = None, method: str | None = None,
                warn: Callable[[str], None] | None = None) -> dict[str, np.ndarray]:
    """Arguments of :func:`crankpress.viz.log_model.log_reconstruction` for a recording's
    derived blocks (``crankpress view --model``), reconstructed by the estimator ``method``
    (``--method``'s spelling; None: the model's default).

    ``metadata`` and ``engine`` are the recording's (its ``RecordingInfo``): the cycles are
    cut and scored with its engine, not the built-in one. Per-cycle errors are the mean over
    the cylinders of that cycle. ``warn(text)`` is called with each reason the cycles lie
    outside the model's validity range.
    """
    from ..process.dataset import cycle_set
    from .multi import outside_range, validity_of

    bundle = load_bundle(model_path)
    key = bundle.method(method, what=f"the model {model_path}")
    cs = cycle_set(derived_blocks, metadata=metadata, engine=engine)
    from .multi import grid_difference

    if (grid := grid_difference(bundle, cs)) is not None:
        raise ValueError(f"{model_path}: {grid}")
    for r in outside_range(validity_of(bundle), cs)[1]:
        if warn is not None:
            warn(r)
    return reconstruction_arrays(bundle, cs, key)


def reconstruction_arrays(bundle: Bundle, cs: CycleSet, method: EstimatorKey | None = None,
                          index: Sequence[int] | np.ndarray | None = None) -> dict[str, np.ndarray]:
    """Target and reconstructed traces of a CycleSet (cycles at ``index``) by the estimator
    ``method`` (None: the bundle's default model), for the viewer."""
    sel = np.arange(len(cs)) if index is None else np.asarray(index)
    pred = bundle.estimators[bundle.default if method is None else method].predict(input_arrays(cs, bundle.inputs))[sel]
    target = cs.merged_bar[sel]
    m = cycle_errors(pred, target, theta0_deg=cycle_theta0_deg(cs), step_deg=cs.step_deg,
                     firing_tdc_deg=cs.firing_tdc_deg, window_deg=cs.owner_window_deg)
    return {"theta_deg": cs.theta_deg[0] - 720.0 * cs.cycles[0], "target_bar": target, "predicted_bar": pred,
            "pmax_err_pct": nanmean(m.pmax_err_pct, axis=1), "angle_err_deg": nanmean(m.theta_err_deg, axis=1),
            "cycles": cs.cycles[sel]}
