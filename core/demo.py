"""``crankpress demo``: the main job, end to end on the simulated test bed.

At this stage of the project the chain is: record an encoder coast-down and a test point
on the simulated test bed, then summarise both recordings. Later stages (calibration,
processing, training, evaluation) join the chain as they land.
"""

from __future__ import annotations

import argparse
from pathlib import Path


def add_demo(sub) -> None:
    p = sub.add_parser(
        "demo",
        help="run the whole job on the simulated test bed (record, then inspect)",
        description=(
            "Run crankpress end to end on the built-in simulated test bed: record an encoder "
            "coast-down and a steady test point into recordings/demo/, then summarise them. "
            "Existing demo recordings are reused, never overwritten (delete them to record anew)."
        ),
        epilog="example:\n  crankpress demo --rpm 1500 --load 10 --cycles 200",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--rpm", type=float, default=1000.0, help="speed set point, rpm (default 1000)")
    p.add_argument("--load", type=float, default=10.0, help="brake torque set point, Nm (default 10)")
    p.add_argument("--cycles", type=int, default=400, help="engine cycles of the test point (default 400)")
    p.add_argument("--seed", type=int, default=0, help="simulator seed (default 0)")
    p.add_argument("--out-dir", type=Path, default=Path("recordings/demo"), help="where recordings go")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=run_demo)


def _record_once(source, path: Path, quiet: bool) -> None:
    from .acquire.record import record

    if path.exists():
        print(f"reusing {path} (delete it to record anew)")
        return
    summary = record(source, path, progress=not quiet)
    print(f"recorded {path}: {summary.duration_s:.1f} s of data at {summary.realtime_factor:.0f}x real time")


def run_demo(args) -> int:
    from .acquire.commands import run_info
    from .acquire.sim.testbed import SimTestBed

    out = args.out_dir
    out.mkdir(parents=True, exist_ok=True)
    coast = out / f"coastdown_seed{args.seed}.mcap"
    point = out / f"sim_{args.rpm:g}rpm_{args.load:g}Nm_seed{args.seed}.mcap"
    print("== 1/3 coast-down of the encoder calibration rig")
    _record_once(SimTestBed(mode="coast_down", seed=args.seed), coast, args.quiet)
    print(f"== 2/3 test point {args.rpm:g} rpm {args.load:g} Nm, {args.cycles} cycles")
    _record_once(
        SimTestBed(speed_rpm=args.rpm, load_nm=args.load, cycles=args.cycles, seed=args.seed),
        point, args.quiet,
    )
    print("== 3/3 what was recorded")
    for path in (coast, point):
        print()
        run_info(argparse.Namespace(file=path, json=False))
    return 0
