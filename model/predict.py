"""Write a model's reconstructed pressure into a derived recording (``crankpress predict``)."""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .. import __version__
from ..conventions import CYCLE_DEG
from ..process.metrics import nanmean
from ..recording import blocks as B
from ..recording.recorder import Recorder
from .estimator import EstimatorKind, label_of
from .evaluate import cycle_errors
from .workflow import Bundle, cycle_theta0_deg, input_arrays, load_bundle

if TYPE_CHECKING:
    from ..engine_description import EngineDescription
    from ..process.dataset import CycleSet

PREDICTED_MERGED_TOPIC = "/model/merged"
PREDICTED_CYCLES_TOPIC = "/model/cycles"
#: Topic and kind of the Marker of a cycle outside the model's validity range.
EVENTS_TOPIC = "/events"
OUTSIDE_KIND = "outside_validity"


def outside_markers(bundle: Bundle, cs: CycleSet) -> tuple[list[B.Marker], list[str]]:
    """A Marker per cycle of ``cs`` outside the model's validity range
    (:func:`crankpress.model.multi.outside_range`), and the reasons.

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
    return markers, reasons


def predicted_blocks(bundle: Bundle, cs: CycleSet, method: EstimatorKind = EstimatorKind.RAGD
                     ) -> Iterator[tuple[str, B.MergedPressure | B.CycleMetrics]]:
    """Blocks of the reconstruction: MergedPressure per cycle and CycleMetrics per cylinder.

    Yields ``(topic, block)``; the measured merged trace is written beside it. The
    CycleMetrics hold Pmax, its angle, the net IMEP and MFB50 of the reconstruction (each
    cylinder's cycle completed outside its window by its measured pressure, see
    :func:`crankpress.model.evaluate.combustion_figures`); the other figures are NaN.
    """
    pred = bundle.estimators[method].predict(input_arrays(cs, bundle.inputs))
    m = cycle_errors(pred, cs.merged_bar, theta0_deg=cycle_theta0_deg(cs), step_deg=cs.step_deg,
                     firing_tdc_deg=cs.firing_tdc_deg, window_deg=cs.owner_window_deg,
                     geometry=cs.engine.corrected_geometry(), p_cyl_meas_bar=cs.pressure_bar)
    nan = float("nan")
    times = cs.time_s
    if times is None:
        raise ValueError("the cycles carry no times (time_s); process the recording again")
    assert m.imep_pred_bar is not None and m.mfb50_pred_deg is not None  # computed: the geometry is given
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
                mfb90_deg=nan, time_s=t0, source=label_of(method))


def write_predictions(model_path: str | Path, processed_path: str | Path, out_path: str | Path, *,
                      overwrite: bool = False, engine: tuple[EngineDescription, str] | None = None,
                      warn: Callable[[str], None] | None = None) -> int:
    """Reconstruct every cycle of a processed recording into a new MCAP; returns the cycle count.

    Cycles outside the model's validity range get a Marker on ``/events``
    (:func:`outside_markers`), counted in the ``prediction`` metadata as
    ``outside_validity_cycles``; ``warn(text)`` is called with each reason.

    ``engine`` = ``(EngineDescription, provenance note)`` overrides the recording's engine
    (e.g. an ``--engine`` file); the output stores the engine used and the note.

    ``out_path`` is written atomically and must be neither input (:mod:`crankpress.recording.output`).
    """
    from ..process.dataset import load_cycles
    from ..recording.output import check_output

    check_output(out_path, inputs=(model_path, processed_path), overwrite=overwrite, what="a recording")

    bundle = load_bundle(model_path)
    cs = load_cycles(processed_path)
    if engine is not None:
        cs = cs.with_engine(*engine)
    meta = {k: v for k, v in cs.metadata.items() if k in ("source", "engine", "test_point", "provenance")}
    meta["prediction"] = {"model": Path(model_path).name, "recording": Path(processed_path).name,
                          "inputs": list(bundle.inputs), "best_epoch": bundle.model.info.get("best_epoch"),
                          "crankpress": __version__}
    markers, reasons = outside_markers(bundle, cs)
    for r in reasons:
        if warn is not None:
            warn(r)
    meta["prediction"]["outside_validity_cycles"] = len(markers)
    by_cycle = {int(m.extra["cycle"]): m for m in markers}
    with Recorder(out_path, meta, overwrite=overwrite, inputs=(model_path, processed_path)) as rec:
        for topic, block in predicted_blocks(bundle, cs):
            if topic == PREDICTED_MERGED_TOPIC and block.cycle in by_cycle:
                rec.write(by_cycle[block.cycle], EVENTS_TOPIC)
            rec.write(block, topic)
    return len(cs)


def reconstruct(model_path: str | Path, derived_blocks: Iterable[Any], *, metadata: dict[str, Any] | None = None,
                engine: EngineDescription | None = None, method: EstimatorKind = EstimatorKind.RAGD,
                warn: Callable[[str], None] | None = None) -> dict[str, np.ndarray]:
    """Arguments of :func:`crankpress.viz.log_model.log_reconstruction` for a recording's
    derived blocks (``crankpress view --model``).

    ``metadata`` and ``engine`` are the recording's (its ``RecordingInfo``): the cycles are
    cut and scored with its engine, not the built-in one. Per-cycle errors are the mean over
    the cylinders of that cycle. ``warn(text)`` is called with each reason the cycles lie
    outside the model's validity range.
    """
    from ..process.dataset import cycle_set
    from .multi import outside_range, validity_of

    bundle = load_bundle(model_path)
    cs = cycle_set(derived_blocks, metadata=metadata, engine=engine)
    for r in outside_range(validity_of(bundle), cs)[1]:
        if warn is not None:
            warn(r)
    return reconstruction_arrays(bundle, cs, method)


def reconstruction_arrays(bundle: Bundle, cs: CycleSet, method: EstimatorKind = EstimatorKind.RAGD,
                          index: Sequence[int] | np.ndarray | None = None) -> dict[str, np.ndarray]:
    """Target and reconstructed traces of a CycleSet (cycles at ``index``), for the viewer."""
    sel = np.arange(len(cs)) if index is None else np.asarray(index)
    pred = bundle.estimators[method].predict(input_arrays(cs, bundle.inputs))[sel]
    target = cs.merged_bar[sel]
    m = cycle_errors(pred, target, theta0_deg=cycle_theta0_deg(cs), step_deg=cs.step_deg,
                     firing_tdc_deg=cs.firing_tdc_deg, window_deg=cs.owner_window_deg)
    return {"theta_deg": cs.theta_deg[0] - 720.0 * cs.cycles[0], "target_bar": target, "predicted_bar": pred,
            "pmax_err_pct": nanmean(m.pmax_err_pct, axis=1), "angle_err_deg": nanmean(m.theta_err_deg, axis=1),
            "cycles": cs.cycles[sel]}
