"""Command-line front ends of the results on CAN: ``--results-can`` of ``record --process``,
``results-dbc`` (the DBC) and ``results-log`` (a processed file's results as a CAN log).

The layout, the encoder and the sink are :mod:`crankpress.process.can_results`; docs/can-results.md.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from ..number_format import number
from .options import add_command, add_input, add_output, add_overwrite, beside_input, option_type, output_or_default

#: The default name's tag of ``results-log``: ``x_processed.mcap`` -> ``x_processed_results.asc``.
RESULTS_TAG = "_results"

if TYPE_CHECKING:
    from ..process.can_results import ResultsCanSink, ResultsLayout
    from ..process.pipeline import PipelineConfig

def _bus(text: str) -> object:
    from ..process.can_results import parse_bus

    return parse_bus(text)


def _can_id(text: str) -> int:
    from ..acquire.can_source import parse_can_id

    try:
        value = parse_can_id(text)
    except ValueError:
        value = -1
    if value < 0:
        raise ValueError(f"{text!r}: must be a CAN identifier, a whole number >= 0 in decimal or 0x hex (e.g. 0x400)")
    return value


def add_layout_options(parser: argparse._ActionsContainer) -> None:
    """``--results-base-id``, ``--results-fd``, ``--results-extended-id``: which DBC the frames follow."""
    from ..process.can_results import DEFAULT_BASE_ID

    parser.add_argument("--results-base-id", type=option_type(_can_id), default=DEFAULT_BASE_ID, metavar="ID",
                        help=f"identifier of the status message, the figure messages follow it "
                             f"(default 0x{DEFAULT_BASE_ID:X}, the shipped DBC's; decimal or 0x hex)")
    parser.add_argument("--results-fd", action="store_true",
                        help="CAN FD frames of 64 bytes (31 figures each) instead of classic 8-byte frames (3 each)")
    parser.add_argument("--results-extended-id", action="store_true", help="29-bit identifiers")


def add_results_can_options(parser: argparse.ArgumentParser, title: str = "with --process; ") -> None:
    """The option group of the results on CAN (``record``, ``process``): the bus, its bit rates and the layout."""
    g = parser.add_argument_group(f"results on CAN ({title}docs/can-results.md)")
    g.add_argument("--results-can", type=option_type(_bus), default=None, metavar="INTERFACE:CHANNEL",
                   help="send every cycle's results per cylinder on this python-can bus, e.g. socketcan:can0, "
                        "pcan:PCAN_USBBUS1, vector:0, virtual:results (default: none)")
    g.add_argument("--results-bitrate", type=option_type(number(int, at_least=1, unit="bit/s")), default=None,
                   metavar="BITRATE", help="bit rate of the results bus, bit/s (where the interface sets it)")
    g.add_argument("--results-data-bitrate", type=option_type(number(int, at_least=1, unit="bit/s")), default=None,
                   metavar="BITRATE", help="CAN FD data-phase bit rate of the results bus, bit/s")
    add_layout_options(g)


def layout_from_args(args: argparse.Namespace) -> ResultsLayout:
    """The :class:`~crankpress.process.can_results.ResultsLayout` of the parsed layout options."""
    from ..process.can_results import results_layout

    return results_layout(base_id=args.results_base_id, fd=args.results_fd, extended=args.results_extended_id)


def check_results_can(args: argparse.Namespace, *, live: bool = True) -> None:
    """Refuse the results options without ``--results-can`` or (``live``: ``record``) without
    ``--process`` (they would be ignored), and a layout whose identifiers do not fit."""
    bus = getattr(args, "results_can", None)
    if bus is None:
        given = [f for f, d in (("--results-bitrate", "results_bitrate"), ("--results-data-bitrate",
                                                                            "results_data_bitrate"))
                 if getattr(args, d, None) is not None]
        if given:
            raise ValueError(f"{given[0]}: sets the results bus; add --results-can INTERFACE:CHANNEL")
        return
    if live and not getattr(args, "process", False):
        raise ValueError(f"--results-can {bus.interface}:{bus.channel}: the results come from the live "
                         "processing; add --process")
    layout_from_args(args)  # identifiers beyond the range: refused before the recording starts


def refuse_without_pressure(args: argparse.Namespace, has_pressure: bool, what: str) -> None:
    """Refuse ``--results-can`` for a recording (``what``) without cylinder pressure: its processing
    derives no per-cycle figures, so the bus would carry the status frames alone."""
    bus = getattr(args, "results_can", None)
    if bus is None or has_pressure:
        return
    raise ValueError(f"--results-can {bus.interface}:{bus.channel}: {what} holds no cylinder pressure, so the "
                     "processing derives no per-cycle figures to send (the bus would carry the status frames "
                     "alone); leave --results-can out, or record the pressure beside the crank")


def open_results_sink(args: argparse.Namespace, config: PipelineConfig) -> ResultsCanSink | None:
    """The sink of ``--results-can`` (None without it): the layout checked and the bus opened
    before the recording starts, every failure a one-line error naming the option."""
    if getattr(args, "results_can", None) is None:
        return None
    return _open_sink(args, config.geometry.n_cylinders, config.cycles_config().indicated)


def _open_sink(args: argparse.Namespace, cylinders: int, indicated: Sequence[int] | None) -> ResultsCanSink:
    from ..process.can_results import ResultsCanSink, ResultsEncoder, open_results_bus

    encoder = ResultsEncoder(layout_from_args(args), cylinders, indicated)
    bus = open_results_bus(args.results_can, fd=args.results_fd, bitrate=args.results_bitrate,
                           data_bitrate=args.results_data_bitrate)
    return ResultsCanSink(bus, encoder)


def open_replay_bus(args: argparse.Namespace, cylinders: int) -> ResultsCanSink | None:
    """``process --results-can``: the sink, its bus opened before the processing starts (None without it)."""
    if getattr(args, "results_can", None) is None:
        return None
    check_results_can(args, live=False)
    return _open_sink(args, cylinders, None)


def replay_results(sink: ResultsCanSink, path: Path, *, sleep: Callable[[float], None] = time.sleep) -> None:
    """Send the results of the processed recording ``path`` on ``sink``'s bus, as a live run
    would have (:func:`~crankpress.process.can_results.results_frames`), each frame at its
    cycle's time after the first (real time); the bus is shut down."""
    from ..process.can_results import results_frames
    from ..recording.reader import open_recording

    blocks = [b for _, _, b in open_recording(path).iter_messages(["/derived/cycles"])]
    sink.encoder.indicated = tuple(sorted({getattr(b, "cylinder", 0) for b in blocks} - {0})) or sink.encoder.indicated
    start = time.monotonic()
    t0_s: float | None = None
    try:
        for frame in results_frames(sink.encoder, blocks, start=False):  # the start went out with the bus
            t0_s = frame.time_s if t0_s is None else t0_s
            wait_s = (frame.time_s - t0_s) - (time.monotonic() - start)
            if wait_s > 0:
                sleep(wait_s)
            sink.send(frame)
    finally:
        sink.close(end=False)


def add_results_dbc(sub: argparse._SubParsersAction) -> None:
    from ..process.can_results import DBC_EXTRA_HINT

    p = add_command(
        sub, "results-dbc", run_results_dbc,
        help="write the DBC of the per-cycle results sent with record --process --results-can",
        description=(
            "Write the CAN database (DBC) that describes the per-cycle results on CAN: per "
            "cylinder, messages of the cycle counter, the flags and 3 figures each (31 on CAN FD), "
            "and a status message; docs/can-results.md. With the defaults it is the DBC shipped "
            f"in the package. Needs cantools ({DBC_EXTRA_HINT})."
        ),
        epilog=(
            "examples:\n"
            "  crankpress results-dbc -o crankpress_results.dbc\n"
            "  crankpress results-dbc --results-base-id 0x600 --results-fd -o results_fd.dbc"
        ),
    )
    add_output(p, "output .dbc (default: print it, to read or to redirect; no file is written unasked)")
    add_overwrite(p)
    add_layout_options(p)


def run_results_dbc(args: argparse.Namespace) -> int:
    from ..process.can_results import results_dbc
    from ..recording.output import OutputKind, atomic_output
    from .options import refuses_existing

    layout = layout_from_args(args)
    text = results_dbc(base_id=args.results_base_id, fd=args.results_fd, extended=args.results_extended_id)
    if args.output is None:
        print(text, end="")
        return 0
    if refuses_existing(args.output, args.overwrite, what=OutputKind.DBC):
        return 2
    with atomic_output(args.output, overwrite=args.overwrite, what=OutputKind.DBC) as tmp:
        tmp.write_text(text)
    print(f"wrote {args.output}: {len(layout.figures)} figures per cylinder in {len(layout.messages)} messages "
          f"and the status 0x{layout.status_id:X}")
    return 0


def add_results_log(sub: argparse._SubParsersAction) -> None:
    p = add_command(
        sub, "results-log", run_results_log,
        help="write a processed recording's per-cycle results as a CAN log (.asc, .blf), as --results-can sends them",
        description=(
            "Write the frames `record --process --results-can` sends, for every cycle of a processed "
            "recording, to a CAN log file, each frame at its cycle's time (the firing TDC): to try "
            "the DBC (`crankpress results-dbc`) in CANape, cantools or a test-bed's import without a bus."
        ),
        epilog=(
            "examples:\n"
            "  crankpress results-log recordings/nominal_processed.mcap -o results.asc\n"
            "  crankpress results-log run_processed.mcap --results-fd -o results_fd.blf"
        ),
    )
    add_input(p, "file", expects="a processed .mcap recording", help="processed recording (.mcap)")
    from ..process.can_results import LOG_WRITERS
    from ..recording.output import OutputKind

    add_output(p, f"output CAN log ({', '.join(LOG_WRITERS)}; "
                  f"{beside_input(OutputKind.CAN_LOG, RESULTS_TAG, example='x_processed.mcap')})")
    add_overwrite(p)
    add_layout_options(p)


def run_results_log(args: argparse.Namespace) -> int:
    from ..process.can_results import LOG_WRITERS, ResultsEncoder, write_results_log
    from ..recording.blocks import CycleMetrics
    from ..recording.info import RecordingInfo, missing_data
    from ..recording.output import OutputKind, atomic_output
    from ..recording.reader import open_recording
    from ..wording import fit
    from .options import refuses_existing

    out = output_or_default(args, args.file, OutputKind.CAN_LOG, RESULTS_TAG)
    if out.suffix.lower() not in LOG_WRITERS:
        raise ValueError(f"--output {out}: a CAN log is one of {', '.join(LOG_WRITERS)} (python-can's writers)")
    layout = layout_from_args(args)
    if refuses_existing(out, args.overwrite, (args.file,), what=OutputKind.CAN_LOG):
        return 2
    rec = open_recording(args.file)
    topic = "/derived/cycles"
    topics = {t.topic for t in rec.topics()}
    if topic not in topics:
        raise ValueError(missing_data(args.file, topics, "per-cycle results", topic))
    cylinders = RecordingInfo.from_recording(rec).engine.geometry.n_cylinders
    blocks = [b for _, _, b in rec.iter_messages([topic, "/events"])]  # the skipped cycles' markers too
    indicated = sorted({b.cylinder for b in blocks if isinstance(b, CycleMetrics)})
    encoder = ResultsEncoder(layout, cylinders, indicated)
    with atomic_output(out, inputs=(args.file,), overwrite=args.overwrite, what=OutputKind.CAN_LOG) as tmp:
        n = write_results_log(blocks, tmp, layout, cylinders, indicated=indicated, suffix=out.suffix, encoder=encoder)
    print(f"wrote {out}: {n} frames")
    beyond = encoder.beyond_range_line()
    if beyond is not None:
        print(fit(f"  warning: {beyond}"))
    return 0


COMMANDS = (add_results_dbc, add_results_log)
