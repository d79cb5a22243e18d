"""``crankpress demo``: the whole mission, end to end on the simulated test bed.

1. record an encoder coast-down and the test points on the simulated test bed;
2. calibrate the encoder from the coast-down;
3. process every test point (calibrated kinematics, pegged pressures, cycle metrics);
4. train the RAGD NARX network on velocity + acceleration at the first test point;
5. score it on unseen cycles at every test point, beside the three baselines, and print
   the table with the paper's figures for comparison;
6. write a Rerun recording (and spawn the viewer where a display exists).

Recordings already present in the output folder are reused, never overwritten.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

EFFORT = {  # epochs, cycles of the training point, cycles of the other points
    "quick": (200, 200, 100),
    "normal": (1000, 400, 150),
    "thorough": (1500, 600, 400),
}
#: Training protocol, as in docs/results.md: 100 training cycles presented in rotating
#: blocks of 10, the next 40 choose the best epoch, test cycles from 150 on.
TRAIN_CYCLES, BLOCK_CYCLES, VAL_CYCLES, TEST_FROM = 100, 10, 40, 150
PAPER = {
    (1000.0, 10.0): "synth. accel. 5.3 % / 1.7 deg; measured accel. ~10 % / 2 deg",
    (1000.0, 20.0): "synth. accel. 7.7 % / 3.8 deg",
    (1500.0, 10.0): "synth. accel. 33.6 % / 4.3 deg",
}


def _point(text: str) -> tuple:
    try:
        rpm, nm = (float(v) for v in text.split("/"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"test points are RPM/NM, e.g. 1000/10; got {text!r}") from None
    return rpm, nm


def add_demo(sub) -> None:
    from .model.ragd import RagdConfig

    p = sub.add_parser(
        "demo",
        help="the whole job on the simulated test bed: record, calibrate, process, train, evaluate, view",
        description=(
            "Run crankpress end to end on the built-in simulated test bed: record an encoder "
            "coast-down and the test points, calibrate the encoder, process every point, train "
            "the RAGD NARX network on crank velocity + acceleration at the first point, score it "
            "on unseen cycles at every point beside the baselines (teacher-forced training, the "
            "physical inverse, the average cycle), print the results with the paper's figures, "
            "and write a Rerun view. Existing recordings in --out-dir are reused."
        ),
        epilog=(
            "examples:\n"
            "  crankpress demo                                   # about 3-5 minutes on 2 cores\n"
            "  crankpress demo --effort quick --points 1000/10   # about a minute\n"
            "  crankpress demo --points 1000/10 1000/20 1500/10 2000/10 --viewer spawn"
        ),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--points", type=_point, nargs="+", default=[(1000.0, 10.0), (1000.0, 20.0), (1500.0, 10.0)],
                   metavar="RPM/NM",
                   help="test points; the model is trained at the first (default 1000/10 1000/20 1500/10)")
    p.add_argument("--effort", choices=sorted(EFFORT), default="normal",
                   help="epochs and cycles: quick, normal (default), thorough")
    p.add_argument("--seed", type=int, default=RagdConfig.seed, help="simulator and weight seed (default %(default)s)")
    p.add_argument("--out-dir", type=Path, default=Path("recordings/demo"), help="where recordings and models go")
    p.add_argument("--viewer", nargs="+", metavar=("MODE", "ARG"), default=None,
                   help="spawn | connect [URL] | save FILE.rrd | none (default: save OUT_DIR/demo.rrd, "
                        "and spawn a viewer too where a display exists)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=run_demo)


def _record_once(source, path: Path, quiet: bool) -> None:
    from .acquire.capture import record

    if path.exists():
        print(f"  reusing {path}")
        return
    s = record(source, path, progress=not quiet)
    print(f"  recorded {path}: {s.duration_s:.1f} s of data at {s.realtime_factor:.0f}x real time")


def _process_once(raw: Path, cal, quiet: bool) -> Path:
    from .process.offline import process_recording

    out = raw.with_name(raw.stem + "_processed.mcap")
    if out.exists():
        print(f"  reusing {out}")
        return out
    s = process_recording(raw, out, calibration=cal, progress=not quiet)
    print(f"  processed {raw.name}: {s.counts.get('MergedPressure', 0)} cycles, "
          f"{len(s.excluded_revolutions)} revolutions excluded, {s.data_s / s.wall_s:.0f}x real time")
    return out


def run_demo(args) -> int:
    import numpy as np

    from .acquire.sim.testbed import SimTestBed
    from .cli.model import _progress_bar
    from .model.evaluate import format_table
    from .model.ragd import RagdConfig
    from .model.workflow import Split, cycle_theta0_deg, evaluate, load_bundle, save_bundle, train_bundle
    from .process.calibration import EncoderCalibration, calibrate_recording
    from .process.dataset import load_cycles

    t_start = time.perf_counter()
    epochs, n_train_point, n_other = EFFORT[args.effort]
    out = args.out_dir
    out.mkdir(parents=True, exist_ok=True)
    points = list(dict.fromkeys(args.points))
    print(f"== 1/6 record: coast-down and {len(points)} test points into {out}/")
    coast = out / "coastdown.mcap"
    _record_once(SimTestBed(mode="coast_down", seed=args.seed), coast, args.quiet)
    raws = []
    for i, (rpm, nm) in enumerate(points):
        cycles = n_train_point if i == 0 else n_other
        path = out / f"sim_{rpm:g}rpm_{nm:g}Nm_{cycles}c_seed{args.seed}.mcap"
        _record_once(SimTestBed(speed_rpm=rpm, load_nm=nm, cycles=cycles, seed=args.seed), path, args.quiet)
        raws.append(path)

    print("== 2/6 calibrate the encoder from the coast-down")
    cal_path = out / "encoder.json"
    if cal_path.exists():
        cal = EncoderCalibration.load(cal_path)
        print(f"  reusing {cal_path}")
    else:
        cal = calibrate_recording(coast)
        cal.save(cal_path)
        err = cal.mark_deg - np.arange(cal.ppr)
        print(f"  {cal_path}: mark errors {err.std():.4f} deg RMS from {cal.revolutions_used} revolutions")

    print("== 3/6 process")
    processed = [_process_once(r, cal, args.quiet) for r in raws]
    sets = [load_cycles(p) for p in processed]

    print(f"== 4/6 train RAGD on velocity + acceleration at {points[0][0]:g} rpm {points[0][1]:g} Nm ({epochs} epochs)")
    train_cs = sets[0]
    split = Split(np.arange(TRAIN_CYCLES), np.arange(TRAIN_CYCLES, TRAIN_CYCLES + VAL_CYCLES),
                  np.arange(TEST_FROM, len(train_cs)))
    model_path = out / f"model_va_{args.effort}.json"
    if model_path.exists():
        bundle = load_bundle(model_path)
        print(f"  reusing {model_path} (delete it to train anew)")
    else:
        ragd = RagdConfig(n_epochs=epochs, seed=args.seed, theta0_deg=cycle_theta0_deg(train_cs),
                          cycles_per_epoch=BLOCK_CYCLES, block_schedule="rotate")
        bundle = train_bundle(train_cs, ("alpha", "omega"), split, ragd=ragd,
                              progress=_progress_bar(epochs, args.quiet),
                              provenance={"recording": processed[0].name,
                                          **{f"recording_{k}": v
                                             for k, v in train_cs.metadata.get("provenance", {}).items()}})
        save_bundle(model_path, bundle)
        print(f"  best epoch {bundle.curves['ragd_best_epoch']} of {epochs}; wrote {model_path}")
    print(f"  (trained on cycles 0-{TRAIN_CYCLES - 1} in blocks of {BLOCK_CYCLES}, epoch chosen on cycles "
          f"{TRAIN_CYCLES}-{TRAIN_CYCLES + VAL_CYCLES - 1}, scored from cycle {TEST_FROM} on)")

    print("== 5/6 evaluate on unseen cycles")
    tables = []
    for (rpm, nm), cs in zip(points, sets):
        index = split.test if cs is train_cs else np.arange(len(cs))
        summaries, _ = evaluate(bundle, cs, index)
        tables.append(((rpm, nm), len(index), summaries))
    print()
    print("Results (mean |error| over cylinders and cycles; RAGD beside the baselines)")
    for (rpm, nm), n, summaries in tables:
        print(f"\n{rpm:g} rpm {nm:g} Nm, {n} unseen cycles" + (" (training point)" if (rpm, nm) == points[0] else ""))
        print(format_table(summaries, "text"))
        if (rpm, nm) in PAPER:
            print(f"  paper at this point: {PAPER[(rpm, nm)]}")
    results = {"effort": args.effort, "seed": args.seed, "epochs": epochs,
                "best_epoch": bundle.curves.get("ragd_best_epoch"),
                "points": [{"rpm": rpm, "nm": nm, "n_cycles": n, "summaries": summaries}
                           for (rpm, nm), n, summaries in tables]}
    from .recording.output import atomic_output

    with atomic_output(out / "results.json", overwrite=True, what="the demo's results") as tmp:
        tmp.write_text(json.dumps(results, indent=1))
    print("\npaper's target: Pmax within 4 %, angle of Pmax within +-2 deg; COV of Pmax here ~9 %, so the "
          "average cycle already scores ~7-8 % with no cycle-by-cycle information")

    print("\n== 6/6 view")
    _view(args, out, processed[0], bundle, train_cs, split)
    print(f"\ndone in {time.perf_counter() - t_start:.0f} s; results in {out / 'results.json'}; compare "
          "docs/results.md (seed-to-seed spread); docs/tutorial.md has the same steps one by one")
    return 0


def _view(args, out: Path, processed: Path, bundle, cs, split) -> None:
    """Write the .rrd (processed data, training curves, reconstruction) and spawn where possible."""
    import numpy as np

    from .cli.viewer import open_job_viewer

    words = args.viewer or ["save", str(out / "demo.rrd")]
    viewer = open_job_viewer(argparse.Namespace(viewer=words), "crankpress demo", model=True, training=True)
    if viewer is None:
        print("  no viewer (--viewer none)")
        return
    from .model.predict import reconstruction_arrays
    from .recording.reader import open_recording
    from .viz.log_blocks import BlockLogger, log_provenance, provenance_markdown
    from .viz.log_model import log_reconstruction, log_training

    rec = open_recording(processed)
    listen = viewer.listener(lambda r: BlockLogger(r, batch_s=1e9))
    for _, _, block in rec.iter_messages():
        listen(block)
    curves = bundle.curves["RAGD"]
    viewer.call(log_training, np.arange(1, len(curves["val_rmse_bar"]) + 1), np.square(curves["train_rmse_bar"]),
                np.square(curves["val_rmse_bar"]), bundle.curves["ragd_best_epoch"])
    viewer.call(log_reconstruction, **reconstruction_arrays(bundle, cs, index=split.test))
    viewer.call(log_provenance, provenance_markdown(rec.metadata, source=str(processed),
                                                    extra={"model": "RAGD NARX, velocity + acceleration"}))
    viewer.close()
    if words[0] == "save":
        print(f"  wrote {words[1]} (open it with `rerun {words[1]}`)")
        if args.viewer is None and (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
            import subprocess
            import sys

            rerun = Path(sys.executable).with_name("rerun")
            subprocess.Popen([str(rerun), "--bind", "127.0.0.1", words[1]],
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            print("  spawned the Rerun viewer")
    elif viewer.errors:
        print(f"  viewer: {viewer.errors[0]}")
