"""Command-line front ends of the process stage: calibrate (and process)."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_calibrate(sub) -> None:
    p = sub.add_parser(
        "calibrate",
        help="encoder calibration table from a coast-down recording",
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
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("file", type=Path, help="coast-down recording (.mcap)")
    p.add_argument("-o", "--output", type=Path, required=True, help="calibration table to write (.json)")
    p.add_argument("--min-speed", type=float, default=0.5,
                   help="use revolutions faster than this fraction of the top speed (default 0.5)")
    p.set_defaults(func=run_calibrate)


def run_calibrate(args) -> int:
    import numpy as np

    from ..acquire.reader import open_recording
    from .calibration import calibrate_from_blocks

    if args.output.exists():
        raise FileExistsError(f"{args.output} exists; choose another name for the calibration")
    rec = open_recording(args.file)
    mode = rec.metadata.get("test_point", {}).get("mode")
    if mode not in (None, "coast_down"):
        print(f"warning: {args.file} is a {mode} recording, not a coast-down; the table may be poor")
    blocks = (b for _, _, b in rec.iter_messages(["/raw/encoder/rev", "/raw/encoder/deg"]))
    cal = calibrate_from_blocks(blocks, min_speed_fraction=args.min_speed, source=args.file.name)
    cal.save(args.output)
    err = cal.mark_deg - np.arange(cal.ppr) * 360.0 / cal.ppr
    print(f"wrote {args.output}")
    print(f"  {cal.revolutions_used} revolutions used; mark errors: RMS {err.std():.4f} deg, "
          f"range {err.min():+.4f} .. {err.max():+.4f} deg")
    print(f"  scatter between revolutions {cal.spread_rms_deg:.5f} deg RMS, "
          f"standard error of the table {cal.std_error_rms_deg:.5f} deg RMS")
    return 0


COMMANDS = (add_calibrate,)
