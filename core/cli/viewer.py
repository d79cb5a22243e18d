"""Command-line front ends of the viz stage: ``view``, and ``--viewer`` for other commands.

Other commands take the live viewer option with::

    from crankpress.cli.viewer import add_viewer_argument, viewer_from_args
    add_viewer_argument(p)                     # in add_<command>
    viewer = viewer_from_args(args)            # in run_<command>; never raises
    listen = viewer.listener(BlockLogger)      # a listener for record(..., listeners=[listen])
    ...
    viewer.close()
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

VIEWER_HELP = ("live view in Rerun: spawn (a native viewer on this machine), connect [URL] "
               "(default rerun+http://127.0.0.1:9876/proxy), save FILE.rrd, or none (default). "
               "A viewer that fails or is closed never stops the job")


def add_viewer_argument(parser: argparse.ArgumentParser, default: str = "none") -> None:
    """Add ``--viewer {spawn | connect [URL] | save FILE.rrd | none}`` to ``parser``."""
    parser.add_argument("--viewer", nargs="+", metavar=("MODE", "ARG"), default=[default], help=VIEWER_HELP)


def viewer_spec_from_args(args):
    """The :class:`~crankpress.viz.stream.ViewerSpec` of parsed ``--viewer`` words (ValueError if bad)."""
    from ..viz.stream import ViewerSpec

    return ViewerSpec.parse(getattr(args, "viewer", None) or ["none"])


def viewer_from_args(args, *, blueprint=None, recording_name: str | None = None):
    """Open the viewer ``args.viewer`` asks for; a failure is reported and gives a disabled viewer.

    An invalid ``--viewer`` raises ValueError (the CLI prints it and exits with status 2).
    """
    from ..viz.blueprint import build_blueprint
    from ..viz.stream import open_viewer

    spec = viewer_spec_from_args(args)
    return open_viewer(spec, blueprint=blueprint if blueprint is not None else build_blueprint(),
                       recording_name=recording_name)


def open_job_viewer(args, recording_name: str, **blueprint_options):
    """The live viewer of a job (record, process, train, ...), or None for ``--viewer none``.

    ``None`` means rerun is not even imported. Otherwise a :class:`~crankpress.viz.stream.Viewer`
    that never raises (a failure is reported once and the job goes on).
    """
    spec = viewer_spec_from_args(args)
    if spec.mode == "none":
        return None
    from ..viz.blueprint import build_blueprint
    from ..viz.stream import open_viewer

    warn = lambda msg: print(f"warning: viewer: {msg}", file=sys.stderr)  # noqa: E731
    return open_viewer(spec, blueprint=build_blueprint(**blueprint_options), recording_name=recording_name,
                       warn=warn)


def block_listener(viewer, **logger_options):
    """A listener logging blocks to ``viewer`` in bulk (list with zero or one element)."""
    if viewer is None:
        return []
    from ..viz.log_blocks import BlockLogger

    return [viewer.listener(lambda rec: BlockLogger(rec, **logger_options))]


def add_view(sub) -> None:
    p = sub.add_parser(
        "view",
        help="show a recording in the Rerun viewer (or write it as .rrd)",
        description=(
            "Log a crankpress recording to Rerun with the default layout: crank speed and "
            "acceleration against crank angle, the cylinder pressures and the merged trace, "
            "per-cycle Pmax, the raw encoder and ADC channels, and the test point with the "
            "run's provenance. Derived topics of a processed file are shown as they are; a "
            "raw recording is run through the processing pipeline (once that stage exists). "
            "With -o the view is written to a .rrd file (open it with `rerun FILE.rrd`); "
            "otherwise a native viewer is spawned, listening on 127.0.0.1 only."
        ),
        epilog=(
            "examples:\n"
            "  crankpress view recordings/nominal.mcap\n"
            "  crankpress view recordings/nominal.mcap -o nominal.rrd && rerun nominal.rrd\n"
            "  crankpress view recordings/nominal.mcap --viewer connect rerun+http://127.0.0.1:9876/proxy"
        ),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("file", type=Path, help="recording (.mcap)")
    p.add_argument("--model", type=Path, help="model file: also show its reconstruction and errors")
    p.add_argument("-o", "--output", type=Path, help="write the view to this .rrd file instead of a viewer")
    add_viewer_argument(p, default="spawn")
    p.add_argument("--truth", action="store_true", help="also show the simulator's /truth/ topics")
    p.add_argument("--adc-stride", type=int, default=1, metavar="N", help="log every N-th ADC sample (default 1)")
    p.add_argument("--reprocess", action="store_true",
                   help="run the pipeline even if the file has derived topics")
    p.set_defaults(func=run_view)


def run_view(args) -> int:
    from ..viz.playback import view_recording
    from ..viz.stream import ViewerSpec

    if args.output is not None:
        if args.output.suffix != ".rrd":
            raise ValueError(f"-o must name a .rrd file, got {args.output}")
        spec = ViewerSpec("save", str(args.output))
    else:
        spec = viewer_spec_from_args(args)
    summary = view_recording(args.file, spec, model=args.model, include_truth=args.truth,
                             adc_stride=args.adc_stride, reprocess=args.reprocess)
    for note in summary.notes:
        print(f"note: {note}")
    if summary.viewer_errors:
        print(f"error: nothing was shown: {summary.viewer_errors[0]}", file=sys.stderr)
        return 2
    where = {"save": f"wrote {spec.target} (open it with `rerun {spec.target}`)",
             "none": "logged nowhere (--viewer none)"}.get(spec.mode, f"sent to the viewer ({spec.mode})")
    print(f"{args.file}: {summary.blocks} blocks from {len(summary.topics)} topics {where}")
    return 0


COMMANDS = (add_view,)
