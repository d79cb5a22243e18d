"""Playback: log a recording (raw topics, derived topics, the pipeline's and model's output).

``crankpress view FILE.mcap [--model MODEL] [-o FILE.rrd]`` ends up in :func:`view_recording`.

Processing: when the file has no ``/derived/...`` topics of its own (or ``reprocess=True``)
the raw blocks go through :func:`crankpress.process.pipeline.process_blocks_live` as they
are logged, and its derived blocks are logged too. Model: ``--model`` adds the
reconstruction of :func:`crankpress.model.predict.reconstruct`. Both are imported only
when used (numba compilation is not paid by a raw-only playback).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field
from pathlib import Path

from ..recording import blocks as B
from ..recording.reader import open_recording
from .blueprint import build_blueprint
from .log_blocks import BlockLogger, log_provenance, provenance_markdown
from .log_model import log_reconstruction
from .stream import ViewerSpec, open_viewer

DERIVED_PREFIX = "/derived/"
TRUTH_PREFIX = "/truth/"
RAW_PREFIX = "/raw/"
DERIVED_TYPES = (B.Kinematics, B.CylinderPressure, B.MergedPressure, B.CycleMetrics)


@dataclass
class PlaybackSummary:
    """What one playback logged, and what could not be done."""

    blocks: int = 0
    topics: list = field(default_factory=list)
    processed: bool = False
    notes: list = field(default_factory=list)
    viewer_errors: list = field(default_factory=list)


def _tee(blocks, listen, summary):
    for block in blocks:
        listen(block)
        summary.blocks += 1
        yield block


#: How much of a raw recording the pipeline runs over, at most, to find the firing TDC for playback, s.
_PHASE_SEARCH_S = 10.0


def _trigger_frame_deg(recording, from_file: bool, live, config) -> float | None:
    """Convention-frame angle of the start trigger (0 or 360 deg), as the processing found
    it: from the file's first derived kinematics block, or by running the pipeline over
    the start of the raw data until it has decided the firing TDC; ``None`` if neither
    says. (Never from the simulator's ``trigger_angle_deg``: that is truth.)"""
    if from_file:
        for _, _, block in recording.iter_messages(["/derived/kinematics"]):
            return float(block.frame_offset_deg)
        return None
    if live is None:
        return None
    raw = (b for t, _, b in recording.iter_messages() if t.startswith(RAW_PREFIX))
    raw = itertools.takewhile(lambda b: getattr(b, "time_s", 0.0) <= _PHASE_SEARCH_S, raw)  # found in ~2 revolutions
    try:
        for block in live(raw, config):
            if type(block).__name__ == "Kinematics":
                return float(block.frame_offset_deg)
    except Exception:  # the main pass reports what the pipeline cannot do
        return None
    return None


def view_recording(path, spec: ViewerSpec, *, model=None, include_truth: bool = False, adc_stride: int = 1,
                   reprocess: bool = False, calibration=None, warn=None) -> PlaybackSummary:
    """Log the recording at ``path`` to the viewer ``spec``; the viewer never raises.

    Parameters
    ----------
    path : path-like
        A crankpress recording (.mcap).
    spec : ViewerSpec
        Where to log (``save`` for a .rrd file).
    model : path-like, optional
        A model file; its reconstruction is logged once the model hook exists.
    include_truth : bool
        Also log ``/truth/...`` (simulated recordings; for evaluation).
    adc_stride : int
        Log every n-th ADC row.
    reprocess : bool
        Run the pipeline even when the file has derived topics (which are then not logged).
    calibration : EncoderCalibration, optional
        Passed to the pipeline.
    """
    path = Path(path)
    recording = open_recording(path)
    topics = [t.topic for t in recording.topics()]
    has_derived = any(t.startswith(DERIVED_PREFIX) for t in topics)
    run_pipeline = reprocess or not has_derived
    wanted = [t for t in topics if (include_truth or not t.startswith(TRUTH_PREFIX))
              and not (run_pipeline and t.startswith(DERIVED_PREFIX))]
    summary = PlaybackSummary(topics=wanted, processed=run_pipeline)
    live = config = None
    if run_pipeline:
        from ..process.pipeline import PipelineConfig
        from ..process.pipeline import process_blocks_live as live
        config = PipelineConfig.from_metadata(recording.metadata, calibration=calibration)
    trigger = _trigger_frame_deg(recording, not run_pipeline, live, config)
    if trigger is None:
        trigger = 0.0
        summary.notes.append("firing TDC unknown (no derived kinematics): the raw encoder's crank angle "
                             "is in the trigger frame (0 = the start trigger)")
    bp = build_blueprint(model=model is not None, training=False, raw=True)
    viewer = open_viewer(spec, recording_name=path.name, blueprint=bp, warn=warn)
    with viewer:
        listen = viewer.listener(lambda rec: BlockLogger(rec, include_truth=include_truth, adc_stride=adc_stride,
                                                         trigger_angle_deg=trigger))
        extra = {"processing": "crankpress pipeline (this run)" if run_pipeline else
                 ("derived topics of the file" if has_derived else "none")}
        if model is not None:
            extra["model"] = str(model)
        if calibration is not None:
            extra["encoder calibration"] = getattr(calibration, "source", "given")
        viewer.call(log_provenance, provenance_markdown(recording.metadata, source=str(path), extra=extra))
        blocks = (b for _, _, b in recording.iter_messages(wanted))
        derived = []
        if run_pipeline:
            for block in live(_tee(blocks, listen, summary), config):
                listen(block)
                derived.append(block)
        else:
            for block in _tee(blocks, listen, summary):
                if model is not None and isinstance(block, DERIVED_TYPES):
                    derived.append(block)
        if model is not None:
            from ..model.predict import reconstruct
            viewer.call(log_reconstruction, **reconstruct(model, derived))
    summary.viewer_errors = list(viewer.errors)
    summary.notes += viewer.notes  # e.g. a server that did not take "follow the newest data"
    return summary
