"""Command-line front end of the TDC offset from motored cycles: ``crankpress tdc``."""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import TYPE_CHECKING

from .engine import add_engine_override
from .options import (
    POSITIVE_FLOAT,
    POSITIVE_INT,
    add_adc_clock_option,
    add_command,
    add_input,
    add_output,
    add_overwrite,
    add_quiet,
    crank_step,
)

if TYPE_CHECKING:
    from ..process.tdc import FiredTdcResult, TdcResult

#: Largest accepted difference between the two methods, deg (``--tolerance``): process.tdc.METHODS_TOLERANCE_DEG
#: (a literal here: importing process.tdc pulls in numba); tests/cli/test_cli_defaults.py keeps the two equal.
DEFAULT_TOLERANCE_DEG = 0.2


def add_tdc(sub: argparse._SubParsersAction) -> None:
    p = add_command(
        sub, "tdc", run_tdc,
        help="the index-to-TDC angle (tdc_offset_deg) from motored cycles, into an engine description",
        description=(
            "Find where the 1 ppr index lies relative to the firing TDC of cylinder 1 from "
            "motored (fuel-cut) cycles with cylinder pressure, by two methods: the angle of peak "
            "pressure plus the thermodynamic loss angle estimated from the trace (a single-zone "
            "fit with wall heat loss and blow-by), and the symmetry of the pressure curve "
            "(corrected for the heat-loss asymmetry; the raw axis is shown too). Each is "
            "reported with its spread over cycles, per cylinder. The offset (the index edge, "
            "or tooth 0 of a tooth wheel, lies tdc_offset_deg crank deg after the firing TDC) is written "
            "into an engine description. Exits non-zero when the methods disagree by more than --tolerance "
            "or no cycle is usable."
        ),
        epilog=(
            "example:\n"
            "  crankpress record --motored --rpm 1000 --cycles 40 -o recordings/motored.mcap\n"
            "  crankpress tdc recordings/motored.mcap --encoder recordings/encoder.json -o engine.toml"
        ),
    )
    add_input(p, "file", expects="a raw .mcap recording of motored cycles", help="raw recording (.mcap) of "
              "motored (fuel-cut) cycles with cylinder pressure")
    add_input(p, "--encoder", expects="an encoder calibration .json",
              help="encoder calibration (.json from `crankpress calibrate`) of an encoder recording")
    add_input(p, "--tooth-calibration", expects="a tooth calibration .json",
              help="learned tooth angles (.json) of a tooth-wheel recording (/raw/teeth/), as for `process`")
    add_input(p, "--engine", expects="an engine description .toml",
              help="engine description (.toml): the TDCs are sought around its [engine] tdc_offset_deg "
                   "(so a large offset is found too), and -o writes a copy of it with the new offset")
    add_engine_override(p)
    add_output(p, "engine description to write (.toml; default: none, only the summary is printed: the offset "
                  "is a measurement to check before it is written)")
    add_overwrite(p)
    p.add_argument("--step", type=crank_step(180.0, 1.0, "0.1 or 0.2"), default=0.1,
                   help="crank-angle grid step of the analysis, deg (default %(default)s; a multiple of 0.1 "
                        "that divides 180)")
    p.add_argument("--tolerance", type=POSITIVE_FLOAT, default=DEFAULT_TOLERANCE_DEG,
                   help="largest accepted difference between the two methods, deg (default %(default)s)")
    p.add_argument("--min-cycles", type=POSITIVE_INT, default=10,
                   help="warn when a cylinder has fewer usable cycles (default %(default)s)")
    p.add_argument("--fired", action="store_true",
                   help="estimate from fired cycles (the polytropic compression before combustion) instead of "
                        "motored ones; taken without it when the recording has no usable motored cycle but fired ones")
    add_adc_clock_option(p)
    add_quiet(p)


def _fmt(v: float) -> str:
    return "    -" if not math.isfinite(v) else f"{v:+.3f}"


def _offset_line(offset_deg: float, reference: str) -> str:
    """The summary's last line: the offset and where ``reference`` (``RecordingKind.angle_reference``) lies."""
    return (f"tdc_offset_deg = {offset_deg:+.3f}: {reference} lies {abs(offset_deg):.3f} deg "
            f"{'after' if offset_deg >= 0 else 'before'} the firing TDC of cylinder 1")


def format_tdc_summary(res: TdcResult, source: Path, tolerance_deg: float,
                       reference: str = "the index edge") -> str:
    """Readable summary of a :class:`~crankpress.process.tdc.TdcResult`; ``reference``: what the offset
    places (``RecordingKind.angle_reference`` of the recording)."""
    import numpy as np

    from ..process.tdc import rejection_groups
    from ..wording import MAX_LINE_CHARS, fit

    cyls = sorted(res.thermodynamic.per_cylinder)
    speed = f"{res.speed_rpm:g} rpm, " if res.speed_rpm else ""
    lines = [f"TDC offset from {source} ({speed}mode {res.mode or 'unknown'}; processed in the index frame, "
             f"TDCs sought around tdc_offset_deg = {res.expected_offset_deg:g}):",
             f"  {'method':<38} {'offset deg':>10} {'std':>6} {'n':>4}"]
    rows = ((res.thermodynamic, "thermodynamic loss angle", "loss angle"),
            (res.symmetry, "curve symmetry, heat-loss corrected", "symmetry"),
            (res.symmetry_raw, "curve symmetry, raw (biased by losses)", "symmetry raw"))
    for m, label, _ in rows:
        lines.append(f"  {label:<38} {_fmt(m.mean_deg):>10} {m.std_deg:6.3f} {m.n:>4}")
    per_line = (MAX_LINE_CHARS - 16) // 9  # cylinder columns of 9 characters beside a 16-character label
    for first in range(0, len(cyls), per_line):  # the per-cylinder means, as many cylinders as fit a line
        part = cyls[first:first + per_line]
        lines.append((f"  {'per cylinder':<14}" + "".join(f"  cyl {c:<3}" for c in part)).rstrip())
        for m, _, short in rows:
            lines.append(f"  {short:<14}" + "".join(
                f"  {_fmt(float(np.mean(m.per_cylinder[c]))) if len(m.per_cylinder[c]) else '    -':>7}"
                for c in part))
    la = res.loss_angle
    lines.append(f"  loss angle fitted from the traces: {la.mean_deg:+.3f} deg (std {la.std_deg:.3f}; "
                 "peak pressure before TDC)")
    lines.append(f"  methods differ by {res.disagreement_deg:.3f} deg (tolerance {tolerance_deg:g}); standard "
                 f"error of the offset {res.thermodynamic.std_deg / math.sqrt(max(res.thermodynamic.n, 1)):.3f} deg")
    lines.append(f"  cylinder-cycles used {res.thermodynamic.n}, rejected {len(res.rejected)}")
    for n, example in rejection_groups(res.rejected):
        lines.append(f"    {n} x {example}")
    for w in res.warnings:
        lines.append(f"warning: {w}")
    lines.append(_offset_line(res.offset_deg, reference))
    return "\n".join(fit(line) for line in lines)


def format_fired_summary(res: FiredTdcResult, source: Path, reference: str = "the index edge") -> str:
    """Readable summary of a :class:`~crankpress.process.tdc.FiredTdcResult`; ``reference`` as
    :func:`format_tdc_summary`'s."""
    import numpy as np

    from ..process.tdc import FIRED_KNOWN_BIAS, _wrap_180, rejection_groups

    speed = f"{res.speed_rpm:g} rpm, " if res.speed_rpm else ""
    per = ", ".join(f"cyl {c} {_wrap_180(float(np.median(v))):+.3f} ({len(v)})"
                    for c, v in res.offsets.per_cylinder.items() if len(v))
    lines = [f"TDC offset from the fired cycles of {source} ({speed}mode {res.mode or 'unknown'}; processed in the "
             "index frame, on a tooth wheel the wheel frame):",
             f"  method: {res.method}",
             f"  median {res.offset_deg:+.3f} deg, spread {res.std_deg:.3f} deg std over {res.n} cylinder-cycles "
             f"(per cylinder: {per or '-'}); start of combustion found {res.soc_deg:+.1f} deg (median)",
             f"  known bias: {FIRED_KNOWN_BIAS}",
             f"  cylinder-cycles used {res.n}, rejected {len(res.rejected)}"]
    for n, example in rejection_groups(res.rejected):
        lines.append(f"    {n} x {example}")
    lines += [f"warning: {w}" for w in res.warnings]
    lines.append(_offset_line(res.offset_deg, reference))
    from ..wording import fit

    return "\n".join(fit(line) for line in lines)


def run_tdc(args: argparse.Namespace) -> int:
    from ..progress import starting
    from ..recording.output import OutputKind, atomic_output, check_output

    inputs = (args.file, args.encoder, args.tooth_calibration, args.engine)
    if args.output is not None:
        check_output(args.output, inputs=inputs, overwrite=args.overwrite, what=OutputKind.ENGINE)
    starting(f"estimating the TDC offset from {args.file}")
    from ..engine_description import set_tdc_offset_text
    from ..process.calibration import EncoderCalibration, encoder_ppr
    from ..process.tdc import TdcError, find_tdc_offset
    from ..recording.info import read_info
    from .engine import check_against, engine_override

    engine = engine_override(args)
    info = read_info(args.file)
    from ..process.offline import check_calibration_options, missing_calibration_warning
    from ..process.tooth_calibration import ToothCalibration

    check_calibration_options(info, encoder=args.encoder, tooth_calibration=args.tooth_calibration)
    check_against(args, engine, info)
    cal: EncoderCalibration | ToothCalibration | None = None
    if args.encoder:
        cal = EncoderCalibration.load(args.encoder, ppr=encoder_ppr(info.metadata))
    elif args.tooth_calibration:
        cal = ToothCalibration.load(args.tooth_calibration)
    elif (missing := missing_calibration_warning(info.chain)) is not None:
        print(missing)
    reference = info.kind.angle_reference if info.kind is not None else "the index edge"
    expected = engine.tdc_offset_deg if engine is not None and engine.tdc_offset_deg is not None else 0.0
    from ..process.tdc import find_fired_tdc_offset

    fired, fres = args.fired, None
    if not fired:
        try:
            res = find_tdc_offset(args.file, calibration=cal, expected_offset_deg=expected,
                                  step_deg=args.step, engine=engine, min_cycles=args.min_cycles,
                                  progress=not args.quiet, adc_clock_ppm=args.adc_clock_ppm)
        except TdcError as e:
            # the pressure decides (its symmetry about the peak), not the recording's mode
            fres = find_fired_tdc_offset(args.file, calibration=cal, engine=engine, step_deg=max(args.step, 0.2),
                                        progress=not args.quiet, adc_clock_ppm=args.adc_clock_ppm)
            if not fres.is_motored:
                print(f"no usable motored cycle ({str(e).split(': ', 1)[-1][:160]}...): the pressure shows "
                      "combustion; estimating from the fired cycles")
                fired = True
            elif (engine is None or engine.tdc_offset_deg is None) and math.isfinite(fres.motored_offset_deg):
                print(f"no usable motored cycle around tdc_offset_deg = {expected:g}; the symmetry axes of the "
                      f"motored cycles put it near {fres.motored_offset_deg:+.1f} deg: searching there")
                res = find_tdc_offset(args.file, calibration=cal, expected_offset_deg=fres.motored_offset_deg,
                                      step_deg=args.step, engine=engine, min_cycles=args.min_cycles,
                                      progress=not args.quiet, adc_clock_ppm=args.adc_clock_ppm)
            else:
                raise
    if fired:
        if fres is None:
            fres = find_fired_tdc_offset(args.file, calibration=cal, engine=engine, step_deg=max(args.step, 0.2),
                                        progress=not args.quiet, adc_clock_ppm=args.adc_clock_ppm)
        print(format_fired_summary(fres, args.file, reference))
        why = fres.usable()
        if why is not None:
            raise TdcError(f"{args.file}: no TDC offset from the fired cycles: {why}; nothing written. Record "
                           "motored (fuel-cut) cycles, `crankpress record --motored`")
        offset = fres.offset_deg
    else:
        print(format_tdc_summary(res, args.file, args.tolerance, reference))
        if not res.disagreement_deg <= args.tolerance:
            raise TdcError(f"{args.file}: the thermodynamic and symmetry methods differ by "
                           f"{res.disagreement_deg:.3f} deg, more than --tolerance {args.tolerance:g} deg; nothing "
                           "written. Check that the cycles are motored and the pegging (manifold channel), or "
                           "record more cycles")
        offset = res.offset_deg
    if args.output is not None:
        try:  # a user's file keeps its other keys and comments; else the recording's engine, whole
            text = set_tdc_offset_text(args.engine.read_text() if args.engine else info.engine.to_toml(), offset)
        except ValueError as e:
            raise ValueError(f"{args.output}: {e}") from None
        with atomic_output(args.output, inputs=inputs, overwrite=args.overwrite, what=OutputKind.ENGINE) as tmp:
            Path(tmp).write_text(text)
        print(f"wrote {args.output}")
    return 0


COMMANDS = (add_tdc,)
