"""Command-line front ends of the viz stage: ``view``, and ``--viewer`` for other commands.

Other commands take the live viewer option with::

    from crankpress.cli.viewer import add_viewer_argument, viewer_from_args
    add_viewer_argument(p)                     # in add_<command>
    viewer = viewer_from_args(args)            # in run_<command>; never raises
    listen = viewer.listener(BlockLogger)      # a listener for record(..., listeners=[listen])
    ...
    viewer.close()

``crankpress view`` is orchestrated here (:func:`view_recording`): the phase pre-pass and the
processing of a raw recording (:func:`crankpress.process.pipeline.run`), the model's
reconstruction (:func:`crankpress.model.predict.reconstruct`); viz only logs the blocks and
arrays it is handed, so it depends on the recording format and the stages' outputs alone.
"""

from __future__ import annotations

import argparse
import itertools
import sys
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from .options import POSITIVE_INT, add_command, add_input, add_output, add_overwrite, add_quiet

if TYPE_CHECKING:
    import rerun.blueprint as rrb

    from ..engine import EngineGeometry
    from ..process.calibration import EncoderCalibration
    from ..process.metrics import MetricsConfig
    from ..process.tooth_calibration import ToothCalibration
    from ..recording.blocks import Block
    from ..recording.reader import Recording
    from ..viz.combustion import CombustionRules
    from ..viz.stream import Viewer, ViewerSpec

VIEWER_HELP = ("live view in Rerun: spawn (a native viewer on this machine), connect [URL] "
               "(default rerun+http://127.0.0.1:9876/proxy), save FILE.rrd, or none (default). "
               "A viewer that fails or is closed never stops the job")


def add_viewer_argument(parser: argparse._ActionsContainer, default: str = "none") -> None:
    """Add ``--viewer {spawn | connect [URL] | save FILE.rrd | none}`` to ``parser``."""
    parser.add_argument("--viewer", nargs="+", metavar=("MODE", "ARG"), default=[default], help=VIEWER_HELP)


def viewer_spec_from_args(args: argparse.Namespace) -> ViewerSpec:
    """The :class:`~crankpress.viz.stream.ViewerSpec` of parsed ``--viewer`` words (ValueError if bad)."""
    from ..viz.stream import ViewerSpec

    spec = ViewerSpec.parse(getattr(args, "viewer", None) or ["none"])
    return ViewerSpec(spec.mode, spec.target, overwrite=bool(getattr(args, "overwrite", False)))


def check_viewer_save(args: argparse.Namespace) -> None:
    """Refuse ``--viewer save FILE`` before the command starts, as any output is refused
    (:func:`crankpress.recording.output.check_output`): FILE exists without ``--overwrite``
    (a command without ``--overwrite`` never replaces it), is a file the command reads, a
    special file, or one of the command's other outputs (:func:`~crankpress.recording.output.declare_output`)."""
    if getattr(args, "viewer", None) in (None, ["none"]):  # the default: nothing to check (rerun not imported)
        return
    from ..recording.output import OutputExistsError, OutputKind, check_other_output, check_output

    spec = viewer_spec_from_args(args)
    if spec.mode != "save" or spec.target is None:
        return
    check_other_output(spec.target, "--viewer save")
    try:
        check_output(spec.target, overwrite=spec.overwrite, what=OutputKind.RERUN)
    except FileExistsError:
        again = "pass --overwrite" if hasattr(args, "overwrite") else "this command never overwrites a file"
        raise OutputExistsError(f"--viewer save {spec.target}: the file exists; choose another name, or {again}") \
            from None


def viewer_from_args(args: argparse.Namespace, *, blueprint: rrb.Blueprint | None = None,
                     recording_name: str | None = None) -> Viewer:
    """Open the viewer ``args.viewer`` asks for; a failure is reported and gives a disabled viewer.

    An invalid ``--viewer`` raises ValueError (the CLI prints it and exits with status 2).
    """
    from ..viz.blueprint import build_blueprint
    from ..viz.stream import open_viewer

    spec = viewer_spec_from_args(args)
    return open_viewer(spec, blueprint=blueprint if blueprint is not None else build_blueprint(),
                       recording_name=recording_name)


def open_job_viewer(args: argparse.Namespace, recording_name: str, **blueprint_options: Any) -> Viewer | None:
    """The live viewer of a job (record, process, train, ...), or None for ``--viewer none``.

    ``None`` means rerun is not even imported. Otherwise a :class:`~crankpress.viz.stream.Viewer`
    that never raises (a failure is reported once and the job goes on).
    """
    if getattr(args, "viewer", None) in (None, ["none"]):  # the default: ViewerSpec alone imports rerun (~1 s)
        return None
    spec = viewer_spec_from_args(args)
    if spec.mode == "none":
        return None
    from ..viz.blueprint import build_blueprint
    from ..viz.stream import open_viewer

    warn = lambda msg: print(f"warning: viewer: {msg}", file=sys.stderr)  # noqa: E731
    return open_viewer(spec, blueprint=build_blueprint(**blueprint_options), recording_name=recording_name,
                       warn=warn)


def block_listener(viewer: Viewer | None, **logger_options: Any) -> list[Callable[[Any], None]]:
    """A listener logging blocks to ``viewer`` in bulk (list with zero or one element)."""
    if viewer is None:
        return []
    from ..viz.log_blocks import BlockLogger

    return [viewer.listener(lambda rec: BlockLogger(rec, **logger_options))]


def combustion_rules(geometry: EngineGeometry, metrics: MetricsConfig | None = None) -> CombustionRules:
    """The chain's rules for the combustion views and pictures: the engine's volume, the heat
    release and the pressure rise of :mod:`crankpress.process.metrics` with its settings."""
    from functools import partial

    from ..process.metrics import MetricsConfig, heat_release_trace, pressure_rise_trace
    from ..viz.combustion import CombustionRules

    return CombustionRules(geometry, partial(heat_release_trace, geometry=geometry,
                                             config=metrics or MetricsConfig()),
                            partial(pressure_rise_trace, config=metrics or MetricsConfig()))


def attach_combustion(listeners: Iterable[Callable[[Any], object]], geometry: EngineGeometry,
                      metrics: MetricsConfig | None = None) -> None:
    """Let the block loggers among ``listeners`` (:func:`block_listener`'s) log the combustion views
    with :func:`combustion_rules` ``(geometry, metrics)``."""
    for listen in listeners:
        logger = getattr(listen, "logger", None)
        if logger is not None and hasattr(logger, "set_combustion"):
            logger.set_combustion(combustion_rules(geometry, metrics))


#: How much of a raw recording the pipeline runs over, at most, to find the firing TDC for playback, s.
PHASE_SEARCH_S = 10.0


@dataclass
class PlaybackSummary:
    """What one playback logged, and what could not be done."""

    blocks: int = 0
    topics: list = field(default_factory=list)
    processed: bool = False
    notes: list = field(default_factory=list)
    viewer_errors: list = field(default_factory=list)


def shown_metadata(recording: Recording) -> dict:
    """The recording's metadata as the viewer's text panel shows it: a test point that does not
    state the speed gets the measured one (revolutions per time), saying so."""
    md = dict(recording.metadata)
    tp = dict(md.get("test_point") or {})
    if tp.get("speed_rpm") is None and tp.get("mode") != "coast_down":
        from ..process.offline import measured_speed_rpm

        speed = measured_speed_rpm(recording)
        if speed is not None:
            md["test_point"] = {**tp, "speed_rpm": round(speed, 1), "speed_from": "measured: revolutions per time"}
    return md


def _tee(blocks: Iterable[object], listen: Callable[[Any], object], summary: PlaybackSummary) -> Iterator[object]:
    """Yield ``blocks`` after handing each to ``listen`` (and counting it)."""
    for block in blocks:
        listen(block)
        summary.blocks += 1
        yield block


def _file_phase_deg(recording: Recording) -> float | None:
    """Convention-frame angle of the start trigger from the file's first derived kinematics block."""
    from ..recording import blocks as B

    for _, _, block in recording.iter_messages(["/derived/kinematics"]):
        if isinstance(block, B.Kinematics):
            return float(block.frame_offset_deg)
    return None


def _pipeline_phase_deg(recording: Recording, process: Callable[[Iterable[object]], Iterable[Block]]) -> float | None:
    """Convention-frame angle of the start trigger (0 or 360 deg) as the processing finds it.

    ``process(blocks)`` (the pipeline) runs over at most the first :data:`PHASE_SEARCH_S` of
    the raw data, until its first kinematics block says where the firing TDC is (about two
    revolutions in); ``None`` if it never does or fails. Never from the simulator's
    ``trigger_angle_deg``: that is truth.
    """
    from ..recording import blocks as B
    from ..recording.codec import RAW_PREFIX

    raw = (b for t, _, b in recording.iter_messages() if t.startswith(RAW_PREFIX))
    start = itertools.takewhile(lambda b: getattr(b, "time_s", 0.0) <= PHASE_SEARCH_S, raw)
    try:
        for block in process(start):
            if isinstance(block, B.Kinematics):
                return float(block.frame_offset_deg)
    except Exception:  # the main pass reports what the pipeline cannot do
        return None
    return None


def view_recording(path: str | Path, spec: ViewerSpec, *, model: str | Path | None = None, include_truth: bool = False,
                   adc_stride: int = 1, reprocess: bool = False,
                   calibration: EncoderCalibration | ToothCalibration | None = None,
                   warn: Callable[[str], object] | None = None, progress: bool = False,
                   method: str | None = None, open_tab: str = "Engine") -> PlaybackSummary:
    """Log the recording at ``path`` to the viewer ``spec`` (``crankpress view``); the viewer never raises.

    A file without ``/derived/...`` topics (or any file with ``reprocess=True``) goes
    through the processing pipeline as it is logged, and the pipeline's blocks are logged
    too; a processed file's derived topics are logged as they are. The raw encoder is put on
    the ``crank_angle`` timeline in the frame the processing found (the file's derived
    kinematics, or a pre-pass of the pipeline over the start of the raw data).

    Parameters
    ----------
    path : path-like
        A crankpress recording (.mcap).
    spec : ViewerSpec
        Where to log (``save`` for a .rrd file).
    model : path-like, optional
        A model file: its reconstruction of the derived blocks (the file's or the
        pipeline's) is logged after the blocks, by its estimator ``method`` (``--method``'s
        spelling; None: the model's default).
    include_truth : bool
        Also log ``/truth/...`` (simulated recordings; for evaluation).
    adc_stride : int
        Log every n-th ADC row.
    reprocess : bool
        Run the pipeline even when the file has derived topics (which are then not logged).
    calibration : EncoderCalibration, optional
        Passed to the pipeline.
    warn : callable, optional
        ``warn(message)`` for viewer failures (default: stderr).
    progress : bool
        Show a progress bar over the file's seconds of data (:func:`crankpress.progress.bar`).
    open_tab : str
        The tab of the layout the viewer opens on ("Engine", "Combustion", "Raw").
    """
    from ..recording import blocks as B
    from ..recording.codec import DERIVED_PREFIX, TRUTH_PREFIX
    from ..recording.info import RecordingInfo
    from ..recording.reader import open_recording
    from ..viz.blueprint import build_blueprint
    from ..viz.log_blocks import BlockLogger, log_provenance, provenance_markdown
    from ..viz.stream import open_viewer

    path = Path(path)
    recording = open_recording(path)
    from ..progress import bar, track_data

    t0_ns, t1_ns = recording.time_range_ns()
    shown = bar((t1_ns - t0_ns) / 1e9, f"logging {path.name}", quiet=not progress)
    info = RecordingInfo.from_recording(recording)
    topics = list(info.topics)
    has_derived = any(t.startswith(DERIVED_PREFIX) for t in topics)
    run_pipeline = reprocess or not has_derived
    wanted = [t for t in topics if (include_truth or not t.startswith(TRUTH_PREFIX))
              and not (run_pipeline and t.startswith(DERIVED_PREFIX))]
    summary = PlaybackSummary(topics=wanted, processed=run_pipeline)
    if run_pipeline:
        from ..process import pipeline

        config = pipeline.PipelineConfig.for_recording(info, calibration=calibration)
        rules = combustion_rules(config.geometry, config.metrics)
        trigger_deg = _pipeline_phase_deg(recording, lambda raw: pipeline.run(raw, config=config))
    else:  # the engine as processed (its volume; the blocks carry the firing TDCs)
        rules = combustion_rules(info.engine.geometry)
        trigger_deg = _file_phase_deg(recording)
    if trigger_deg is None:
        trigger_deg = 0.0
        if info.kind is not None and info.kind.chain == "encoder":  # only an encoder is put on that timeline
            summary.notes.append("firing TDC unknown (no derived kinematics): the raw encoder's crank angle "
                                 "is in the trigger frame (0 = the start trigger)")
    extra = {"processing": "crankpress pipeline (this run)" if run_pipeline else "derived topics of the file"}
    if model is not None:
        extra["model"] = str(model)
    if calibration is not None:
        extra["encoder calibration"] = getattr(calibration, "source", "given")
    layout: dict[str, Any] = {"model": model is not None, "training": False, "raw": True,
                              "n_cylinders": info.engine.geometry.n_cylinders,
                              "band": "/model/cycles" in topics,  # a prediction: Pmax with its error bar
                              "teeth": bool(info.tooth_topics),  # the Raw tab's tooth periods
                              "open_tab": open_tab}
    # a .rrd gets its one blueprint at the end (open_on_first_cycle), a live viewer one now too
    viewer = open_viewer(spec, recording_name=path.name, warn=warn,
                         blueprint=None if spec.mode == "save" else build_blueprint(**layout))
    with viewer, shown:
        indicated = (config.cylinders if run_pipeline and config is not None else
                     recording.metadata.get("provenance", {}).get("indicated_cylinders"))
        listen = viewer.listener(lambda rec: BlockLogger(rec, include_truth=include_truth, adc_stride=adc_stride,
                                                         trigger_angle_deg=trigger_deg, cylinders=indicated,
                                                         combustion=rules))
        viewer.call(log_provenance, provenance_markdown(shown_metadata(recording), source=str(path), extra=extra))
        blocks = _tee(track_data((b for _, _, b in recording.iter_messages(wanted)), shown), listen, summary)
        if run_pipeline:  # each raw block is logged as the pipeline takes it, each derived one as it is made
            derived = list(pipeline.run(blocks, config=config, listeners=[listen]))
        else:  # every block is logged by the tee; the file's derived ones are kept for the model
            keep = (B.Kinematics, B.CylinderPressure, B.MergedPressure, B.CycleMetrics) if model is not None else ()
            derived = [b for b in blocks if isinstance(b, keep)]
        if model is not None:
            from ..model.predict import reconstruct
            from ..viz.log_model import log_reconstruction

            def warn(reason: str) -> None:
                from ..wording import fit

                print(fit(f"warning: {path.name}: {reason}; the model {Path(model).name} may be far off there"),
                      file=sys.stderr)

            # scored with the recording's engine
            arrays = reconstruct(model, derived, metadata=info.metadata, engine=info.engine, warn=warn, method=method)
            viewer.call(log_reconstruction, **arrays)
        logger = getattr(listen, "logger", None)
        viewer.open_on_first_cycle(logger.span if logger is not None else None, **layout)
    summary.viewer_errors = list(viewer.errors)
    summary.notes += viewer.notes  # e.g. a server that did not take "follow the newest data"
    return summary


def add_view(sub: argparse._SubParsersAction) -> None:
    p = add_command(
        sub, "view", run_view,
        help="show a recording in the Rerun viewer (or write it as .rrd)",
        description=(
            "Log a crankpress recording to Rerun with the default layout: crank speed and "
            "acceleration against crank angle, the cylinder pressures and the merged trace, "
            "per-cycle Pmax, the raw encoder and ADC channels, and the test point with the "
            "run's provenance; a Combustion tab with the p-V diagram (log-log), the heat release, "
            "its rate and dp/dθ over crank angle, and per-cycle scatters. Derived topics of a "
            "processed file are shown as they are; a raw recording is run through the processing pipeline. "
            "With -o the view is written to a .rrd file (open it with `rerun FILE.rrd`); "
            "otherwise a native viewer is spawned, listening on 127.0.0.1 only."
        ),
        epilog=(
            "examples:\n"
            "  crankpress view recordings/nominal.mcap\n"
            "  crankpress view recordings/nominal.mcap -o nominal.rrd && rerun nominal.rrd\n"
            "  crankpress view recordings/nominal.mcap --viewer connect rerun+http://127.0.0.1:9876/proxy"
        ),
    )
    add_input(p, "file", expects="a .mcap recording", help="recording (.mcap)")
    from .model import add_model_option

    add_model_option(p, "model JSON (from `crankpress train`): also show its reconstruction and errors",
                     required=False)
    from .model import add_method_option

    add_method_option(p)
    add_output(p, "write the view to this .rrd file instead of a viewer (default: none, the viewer is opened)")
    add_overwrite(p)
    add_quiet(p)
    add_viewer_argument(p, default="spawn")
    p.add_argument("--truth", action="store_true", help="also show the simulator's /truth/ topics")
    p.add_argument("--adc-stride", type=POSITIVE_INT, default=1, metavar="N",
                   help="log every N-th ADC sample (default 1)")
    p.add_argument("--tab", choices=("engine", "combustion", "raw"), default="engine",
                   help="the tab the viewer opens on (default engine; combustion: p-V log-log, heat release, "
                        "dp/dθ, per-cycle scatters)")
    p.add_argument("--reprocess", action="store_true",
                   help="run the pipeline even if the file has derived topics")


def run_view(args: argparse.Namespace) -> int:
    from ..progress import starting

    if args.output is not None:
        if args.output.suffix != ".rrd":
            raise ValueError(f"-o must name a .rrd file, got {args.output}; give -o NAME.rrd, or leave -o out to "
                             "open the viewer")
        from ..recording.output import OutputKind, check_output

        check_output(args.output, inputs=(args.file, args.model), overwrite=args.overwrite, what=OutputKind.RERUN)
    if args.method is not None:  # an estimator the model has, checked before the viewer starts
        if args.model is None:
            raise ValueError(f"--method {args.method}: names an estimator of a model; give --model MODEL too")
        from ..model.workflow import load_bundle

        load_bundle(args.model).method(args.method, what=f"the model {args.model}")
    starting(f"logging {args.file}" + (f" with {args.model}" if args.model else "")
             + (f" into {args.output}" if args.output else " to the viewer"))
    from ..viz.stream import ViewerSpec  # imports rerun (a second or two)

    if args.output is not None:
        spec = ViewerSpec("save", str(args.output), overwrite=args.overwrite)
    else:
        spec = viewer_spec_from_args(args)
    summary = view_recording(args.file, spec, model=args.model, include_truth=args.truth,
                             adc_stride=args.adc_stride, reprocess=args.reprocess, progress=not args.quiet,
                             method=args.method, open_tab=args.tab.capitalize())
    for note in summary.notes:
        print(f"note: {note}")
    if summary.viewer_errors:
        print(f"error: nothing was shown: {summary.viewer_errors[0]}", file=sys.stderr)
        return 2
    from ..wording import fit, plural

    where = {"save": f"wrote {spec.target} (open it with `rerun {spec.target}`)",
             "none": f"{args.file}: logged nowhere (--viewer none)"}.get(
        spec.mode, f"{args.file}: sent to the viewer ({spec.mode})")
    print(fit(where))
    print(fit(f"  {plural(summary.blocks, 'block')} from {plural(len(summary.topics), 'topic')} of {args.file}"))
    return 0


COMMANDS = (add_view,)
