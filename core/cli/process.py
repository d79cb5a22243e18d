"""Command-line front ends of the process stage: calibrate (and process)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..recording.output import PROCESSED_TAG
from .options import (
    FRACTION,
    add_adc_clock_option,
    add_command,
    add_input,
    add_output,
    add_overwrite,
    add_quiet,
    add_write_options,
    beside_input,
    crank_step,
    output_or_default,
)

#: The calibration's default names' tags: ``coastdown.mcap`` -> ``coastdown_encoder.json`` (calibrate;
#: ``_teeth.json`` for a tooth wheel).
ENCODER_TAG, TEETH_TAG = "_encoder", "_teeth"


def add_calibrate(sub: argparse._SubParsersAction) -> None:
    p = add_command(
        sub, "calibrate", run_calibrate,
        help="encoder (or tooth-wheel) calibration table from a coast-down recording",
        description=(
            "Compute the true angle of every degree mark of the encoder from a coast-down "
            "recording (the disc coasting to rest on the calibration rig): a spline through "
            "the 1-ppr times predicts when each ideal 1-deg position is passed, the measured "
            "edges give each mark's error, averaged over the revolutions. The table is "
            "written as JSON and used by every later `crankpress process --encoder`."
        ),
        epilog=(
            "example:\n"
            "  crankpress record --coast-down -o recordings/coastdown.mcap\n"
            "  crankpress calibrate recordings/coastdown.mcap -o recordings/encoder.json"
        ),
    )
    add_input(p, "file", expects="a coast-down .mcap recording", help="coast-down recording (.mcap)")
    from ..recording.output import OutputKind

    default = beside_input(OutputKind.CALIBRATION, ENCODER_TAG, "coastdown.mcap")
    add_output(p, f"calibration table to write (.json; {default}, or {TEETH_TAG}.json for a tooth wheel)")
    add_overwrite(p)
    p.add_argument("--method", choices=("coast_down", "overrun"), default="coast_down",
                   help="for a tooth-wheel recording: the segment is a coast-down or an overrun (fuel cut-off)")
    p.add_argument("--min-speed", type=FRACTION, default=0.5,
                   help="use revolutions faster than this fraction of the top speed (default 0.5)")
    add_quiet(p)


def run_calibrate(args: argparse.Namespace) -> int:
    from ..progress import starting

    starting(f"calibrating from {args.file}")
    import numpy as np

    from ..process.calibration import calibrate_from_blocks, encoder_ppr
    from ..process.edges import counter_origin_from_metadata
    from ..process.offline import read_blocks, read_counter_blocks
    from ..progress import bar, track_data
    from ..recording.output import OutputKind, check_output
    from ..recording.reader import open_recording
    from ..wording import plural

    rec = open_recording(args.file)
    t0_ns, t1_ns = rec.time_range_ns()
    progress = bar((t1_ns - t0_ns) / 1e9, f"calibrating from {args.file.name}", quiet=args.quiet)
    teeth = [t.topic for t in rec.topics() if t.topic.startswith("/raw/teeth/")]
    mode = rec.metadata.get("test_point", {}).get("mode")
    of_teeth = bool(teeth) and not any(t.topic.startswith("/raw/encoder/") for t in rec.topics())
    output_or_default(args, args.file, OutputKind.CALIBRATION, TEETH_TAG if of_teeth else ENCODER_TAG)
    check_output(args.output, inputs=(args.file,), overwrite=args.overwrite, what=OutputKind.CALIBRATION)
    if of_teeth:
        from ..process.tooth_calibration import learn_tooth_angles_from_blocks

        check_calibration_method(args.method, mode, args.file)

        with progress:
            tcal = learn_tooth_angles_from_blocks(track_data(read_blocks(rec, teeth[:1]), progress),
                                                  method=args.method, source=args.file.name)
        tcal.save(args.output, inputs=(args.file,), overwrite=args.overwrite)
        print(f"wrote {args.output}: {plural(tcal.teeth - tcal.missing, 'tooth angle')} from "
              f"{plural(tcal.revolutions_used, 'revolution')} ({args.method}); "
              f"tooth errors RMS {np.std(tcal.error_deg):.4f} deg")
        return 0
    if args.method != "coast_down":
        raise ValueError(f"--method {args.method}: {args.file} is an encoder recording, calibrated from a coast-down "
                         "of the encoder rig; --method is for a tooth-wheel recording (leave it out)")
    if mode not in (None, "coast_down"):
        print(f"warning: {args.file} is a {mode} recording, not a coast-down; the table may be poor")
    blocks = track_data(read_counter_blocks(rec, ["/raw/encoder/rev", "/raw/encoder/deg"]), progress)
    try:
        with progress:
            cal = calibrate_from_blocks(blocks, ppr=encoder_ppr(rec.metadata) or 360,
                                        min_speed_fraction=args.min_speed, source=args.file.name,
                                        origin=counter_origin_from_metadata(rec.metadata))
    except ValueError as exc:
        raise type(exc)(f"{args.file}: {exc}") from None
    cal.save(args.output, inputs=(args.file,), overwrite=args.overwrite)
    err = cal.mark_deg - np.arange(cal.ppr) * 360.0 / cal.ppr
    print(f"wrote {args.output}")
    print(f"  {plural(cal.revolutions_used, 'revolution')} used; mark errors: RMS {err.std():.4f} deg, "
          f"range {err.min():+.4f} .. {err.max():+.4f} deg")
    print(f"  scatter between revolutions {cal.spread_rms_deg:.5f} deg RMS, "
          f"standard error of the table {cal.std_error_rms_deg:.5f} deg RMS")
    print(f"  expected residual of the table: {cal.std_error_rms_deg:.5f} deg RMS "
          f"({cal.std_error_rms_deg / max(float(err.std()), 1e-300):.1%} of the mark errors)")
    return 0


def check_calibration_method(method: str, mode: str | None, path: Path) -> None:
    """Refuse ``--method overrun`` on a recording whose ``test_point.mode`` says it is not a
    fuel cut-off: the overrun method averages whole engine cycles of an engine turning without
    combustion (mode ``"motored"``), whose speed ripple repeats every cycle and cancels in
    the mean; a fired test point's combustion ripple varies from cycle to cycle and would
    be learned as tooth errors, and a coast-down is ``--method coast_down``. A recording that
    states no mode is taken as the user says. ``--method coast_down`` on a fired or motored
    recording only warns, as for an encoder."""
    if method == "overrun" and mode in ("test_point", "coast_down"):
        what = "a fired test point" if mode == "test_point" else "a coast-down (use --method coast_down)"
        raise ValueError(f"--method overrun: {path} is {what} (test_point.mode = {mode!r}); the overrun method "
                         "needs a fuel cut-off, the engine turning without combustion; record a motored run "
                         "(`crankpress record --motored`, or [operating_point] mode = \"motored\" in the engine "
                         "description of an import)")
    if method == "coast_down" and mode not in (None, "coast_down"):
        print(f"warning: {path} is a {mode} recording, not a coast-down; the table may be poor "
              "(--method overrun is for a fuel cut-off)")


def add_process(sub: argparse._SubParsersAction) -> None:
    p = add_command(
        sub, "process", run_process,
        help="process a raw recording into derived kinematics, pressures and cycle metrics",
        description=(
            "Run the processing chain over a raw recording: edge times, revolution checks, "
            "calibrated crank speed and acceleration on the angle grid (order-filtered), "
            "pressure mapped to crank angle and pegged, firing-TDC detection, the merged "
            "trace and per-cycle metrics (Pmax, angle of Pmax, IMEP, PMEP, MFB10/50/90). "
            "The output is a new MCAP file with /derived/ topics and provenance; revolutions "
            "and cycles that could not be used are listed, never silently repaired."
        ),
        epilog=(
            "example:\n"
            "  crankpress process recordings/nominal.mcap --encoder recordings/encoder.json \\\n"
            "      -o recordings/nominal_processed.mcap"
        ),
    )
    add_input(p, "file", expects="a raw .mcap recording", help="raw recording (.mcap)")
    add_input(p, "--encoder", expects="an encoder calibration .json",
              help="encoder calibration (.json from `crankpress calibrate`); "
                   "without it the marks are taken as exactly 1 deg apart (not recommended)")
    from ..recording.output import OutputKind

    add_output(p, f"derived recording ({beside_input(OutputKind.RECORDING, PROCESSED_TAG)})")
    # PipelineConfig.step_deg (a literal here: importing process.pipeline pulls in numba, a second
    # on every `crankpress --help`); tests/cli/test_cli_defaults.py keeps the two equal
    p.add_argument("--step", type=crank_step(360.0, 10.0, "1.0, or 0.5 for a finer grid"), default=1.0,
                   help="crank-angle grid step, deg, of the pressure and, on an encoder, of the speed and "
                        "acceleration: a multiple of 0.1 that divides 360, at most 10 (default %(default)s); on a "
                        "tooth wheel the speed and acceleration are on the tooth pitch, cut into the fewest equal "
                        "parts that give more than 36 samples a revolution (6 deg on a 60-2 wheel, 5 on a 36-1)")
    from ..engine_description import PEGGING_METHODS

    p.add_argument("--pegging", choices=PEGGING_METHODS, default="auto",
                   help="how the piezo pressure is pegged: two-BDC on the manifold pressure p_man, a polytropic "
                        "fit on compression, two_point (the polytropic law through the means at -100 and -30 deg, "
                        "n = the engine description's [pegging] polytropic_n, else 1.32), a fixed pressure at "
                        "intake BDC, or exhaust (the exhaust back pressure over the exhaust stroke, +240..+300 deg: "
                        "the channel p_exh, else [pegging] exhaust_bar); absolute (an absolute sensor) or none (a "
                        "trace pegged already) keep the pressure as recorded; auto (default) = manifold when p_man "
                        "is recorded, else polytropic")
    add_adc_clock_option(p)
    p.add_argument("--one-thread", action="store_true",
                   help="read, process and write in one thread (default: the reading and the writing run in "
                        "threads of their own beside the processing; the derived file is the same)")
    add_input(p, "--tooth-calibration", expects="a tooth calibration .json",
                   help="learned tooth angles (.json) for a tooth-wheel recording (e.g. an imported CAN log); "
                        "recordings with /raw/teeth/ and no encoder topics go through the production-wheel path")
    from .engine import add_engine_option

    add_engine_option(p)
    add_write_options(p)
    from .can_results import add_results_can_options
    from .viewer import add_viewer_argument

    add_results_can_options(p, "sent after the processing, each cycle at its time; ")
    add_viewer_argument(p)


def run_process(args: argparse.Namespace) -> int:
    from ..progress import starting
    from ..recording.output import OutputKind, check_output

    out = output_or_default(args, args.file, OutputKind.RECORDING, PROCESSED_TAG)
    check_output(out, inputs=(args.file, args.encoder, args.tooth_calibration, args.engine),
                 overwrite=args.overwrite, what=OutputKind.RECORDING)
    from .viewer import check_viewer_save

    check_viewer_save(args)
    starting(f"processing {args.file} into {out}")
    import functools

    from ..process.offline import format_summary, plan_processing, process_file, refuse_unusable

    plan = plan_processing(args.file, encoder=args.encoder, tooth_calibration=args.tooth_calibration,
                           engine=args.engine, engine_override=args.engine_override, progress=not args.quiet,
                           say=print, warn=functools.partial(print, file=sys.stderr),
                           adc_clock_ppm=args.adc_clock_ppm)
    engine = plan.engine
    from .can_results import open_replay_bus, refuse_without_pressure
    from .viewer import block_listener, open_job_viewer

    refuse_without_pressure(args, plan.info.has_adc, str(args.file))
    results = open_replay_bus(args, engine.geometry.n_cylinders)  # the bus opened (or refused) before processing

    viewer = open_job_viewer(args, out.name)
    listeners = block_listener(viewer, batch_s=10.0, raw_kinematics=False, compact=True)
    if listeners:  # the combustion views, with the engine it is processed with (its volume)
        from .viewer import attach_combustion

        attach_combustion(listeners, engine.geometry)
    summary = process_file(args.file, out, step_deg=args.step, pegging_method=args.pegging, overwrite=args.overwrite,
                           progress=not args.quiet, listeners=listeners, plan=plan, overlap=not args.one_thread)
    if viewer is not None:
        viewer.close()
    refusal = refuse_unusable(summary, args.file)
    print(format_summary(summary))
    if results is not None:
        from .can_results import replay_results

        if summary.path.exists():
            replay_results(results, summary.path)
        else:
            results.close()
        print(f"  {results.summary()}")
    if refusal is None:
        return 0
    print(refusal, file=sys.stderr)
    return 1


COMMANDS = (add_calibrate, add_process)
