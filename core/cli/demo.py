"""``crankpress demo``: the whole mission, end to end on the simulated test bed.

1. record an encoder coast-down and the test points on the simulated test bed (and the
   operating map of the multi-condition model: four grid points and an unseen point
   between them);
2. calibrate the encoder from the coast-down;
3. process every recording (calibrated kinematics, pegged pressures, cycle metrics);
4. train the RAGD NARX network on velocity + acceleration at the first test point (the
   paper's single-point protocol);
5. score it on unseen cycles at every test point, beside the baselines, and print the
   table with the paper's figures for comparison;
6. train the multi-condition model exactly as ``crankpress study`` trains its "multi" job
   (1000/10, 1000/20, 2000/10, 2000/20: 30 training and 10 validation cycles each,
   velocity scaled by the mean speed; :func:`crankpress.cli.study.job_settings`, trained by
   :func:`crankpress.model.workflow.train_recordings`) and
   score it at the unseen 1500 rpm 15 Nm, inside the trained range, beside the baselines
   and the single-point model there, and on the unseen cycles of its trained points
   (``--no-multi`` leaves this step out);
7. write a Rerun recording (and spawn the viewer where a display exists).

Recordings already present in the output folder are reused, never overwritten. The
multi-condition model's recordings are those of the study (simulator seed 0, 400 cycles
each at effort normal), so with the default seed the demo's model and figures are those of
the study's weight-seed-0 run on the same machine, bit for bit (``.ci/check_demo.py``
compares them with the study's spread over weight seeds).
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..wording import factor, seconds

if TYPE_CHECKING:
    from collections.abc import Sequence

    import numpy as np

    from ..acquire.sim.testbed import SimTestBed
    from ..model.workflow import Bundle, Split
    from ..process.calibration import EncoderCalibration
    from ..process.dataset import CycleSet

EFFORT = {  # epochs, cycles of the training point, cycles of the other points
    "quick": (200, 200, 100),
    "normal": (1000, 400, 150),
    "thorough": (1500, 600, 400),
}
#: Training protocol, as in docs/results.md: 100 training cycles presented in rotating
#: blocks of 10, the next 40 choose the best epoch, test cycles from 150 on.
TRAIN_CYCLES, BLOCK_CYCLES, VAL_CYCLES, TEST_FROM = 100, 10, 40, 150
#: Multi-condition model: epochs, cycles per grid-point recording, cycles of the unseen point.
#: At "normal" the recordings are the study's (400 cycles: the simulator solves the
#: operating point on the first min(cycles, 200) cycles, so only recordings of at least 200
#: cycles share their first cycles with the study's), and so is the scoring.
MULTI_EFFORT = {
    "quick": (150, 200, 200),
    "normal": (1000, 400, 400),
    "thorough": (1500, 400, 400),
}
#: The unseen operating point inside the multi-condition model's range (the study's first
#: grid test point).
MULTI_TEST_POINT = (1500.0, 15.0)
PAPER = {
    (1000.0, 10.0): "synth. accel. 5.3 % / 1.7 deg; measured accel. ~10 % / 2 deg",
    (1000.0, 20.0): "synth. accel. 7.7 % / 3.8 deg",
    (1500.0, 10.0): "synth. accel. 33.6 % / 4.3 deg",
}


def _point(text: str) -> tuple[float, float]:
    """``RPM/NM``: a speed > 0 rpm and a finite load (the simulator's --rpm and --load)."""
    from ..number_format import number

    try:
        rpm_text, nm_text = text.split("/")
        return float(number(float, above=0)(rpm_text)), float(number(float)(nm_text))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: must be RPM/NM, a speed > 0 rpm and a finite load in N m, "
                                         "e.g. 1000/10") from None


def add_demo(sub: argparse._SubParsersAction) -> None:
    from .model_defaults import SEED as DEFAULT_SEED
    from .options import SEED, add_quiet

    p = sub.add_parser(
        "demo",
        help="the whole job on the simulated test bed: record, calibrate, process, train, evaluate, view",
        description=(
            "Run crankpress end to end on the built-in simulated test bed: record an encoder "
            "coast-down and the test points, calibrate the encoder, process every point, train "
            "the RAGD NARX network on crank velocity + acceleration at the first point (the paper's "
            "single-point protocol), score it on unseen cycles at every point beside the baselines "
            "(teacher-forced training, the physical inverse, the average cycle, the inverse model, "
            "the lagged inverse) and print the results with the paper's figures. Then train a "
            "multi-condition model over four operating points (1000/10, 1000/20, 2000/10, 2000/20 "
            "rpm/Nm, as the \"multi\" job of `crankpress study`: RAGD learning on the lagged "
            "inverse) and score it at the unseen 1500 rpm 15 Nm inside "
            "that range, beside the baselines and the single-point model there, and on the unseen "
            "cycles of its trained points. Write a Rerun view. Existing recordings and models in "
            "--out-dir are reused; the results go to OUT_DIR/results.json."
        ),
        epilog=(
            "examples:\n"
            "  crankpress demo                                   # about 2-4 minutes on 2 cores\n"
            "  crankpress demo --no-multi                        # the single-point model only\n"
            "  crankpress demo --effort quick --points 1000/10   # about a minute\n"
            "  crankpress demo --points 1000/10 1000/20 1500/10 2000/10 --viewer spawn\n"
            "\n"
            "After `make demo`, `python .ci/check_demo.py` compares both models' figures with the\n"
            "seed-to-seed spread of docs/results.md (effort normal)."
        ),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--points", type=_point, nargs="+", default=[(1000.0, 10.0), (1000.0, 20.0), (1500.0, 10.0)],
                   metavar="RPM/NM",
                   help="test points; the single-point model is trained at the first (default 1000/10 1000/20 "
                        "1500/10)")
    p.add_argument("--effort", choices=sorted(EFFORT), default="normal",
                   help="epochs and cycles of both models: quick, normal (default; the study's), thorough")
    p.add_argument("--seed", type=SEED, default=DEFAULT_SEED,
                   help="simulator and weight seed (default %(default)s); the multi-condition model takes it as "
                        "its weight seed, its recordings are the study's (simulator seed 0)")
    p.add_argument("--out-dir", type=Path, default=Path("recordings/demo"), help="where recordings and models go")
    p.add_argument("--viewer", nargs="+", metavar=("MODE", "ARG"), default=None,
                   help="spawn | connect [URL] | save FILE.rrd | none (default: save OUT_DIR/demo.rrd, "
                        "and spawn a viewer too where a display exists)")
    p.add_argument("--no-multi", action="store_true",
                   help="leave out the multi-condition model (its recordings, training and scoring)")
    add_quiet(p, "no progress bars")
    p.set_defaults(func=run_demo)


def _record_once(source: SimTestBed, path: Path, quiet: bool) -> None:
    from ..acquire.capture import record

    if path.exists():
        print(f"  reusing {path}")
        return
    s = record(source, path, progress=not quiet)
    from ..recording.info import read_info

    print(f"  recorded {path}: {seconds(read_info(path).duration_s or 0.0)} of data "
          f"at {factor(s.realtime_factor)} real time")


def _process_once(raw: Path, cal: EncoderCalibration, quiet: bool) -> Path:
    from ..process.offline import process_recording

    out = raw.with_name(raw.stem + "_processed.mcap")
    if out.exists():
        print(f"  reusing {out}")
        return out
    s = process_recording(raw, out, calibration=cal, progress=not quiet)
    from ..wording import plural

    rate = s.data_s / s.wall_s if s.wall_s > 0 else float("inf")
    print(f"  processed {raw.name}: {s.counts.get('MergedPressure', 0)} cycles, "
          f"{plural(len(s.excluded_revolutions), 'revolution')} excluded, {factor(rate)} real time")
    return out


def _raw_name(out: Path, rpm: float, nm: float, cycles: int, seed: int) -> Path:
    return out / f"sim_{rpm:g}rpm_{nm:g}Nm_{cycles}c_seed{seed}.mcap"


def run_demo(args: argparse.Namespace) -> int:
    from ..progress import starting

    starting(f"demo: the whole job on the simulated test bed, into {args.out_dir}/ (effort {args.effort})")
    import numpy as np

    from ..acquire.sim.testbed import SimTestBed
    from ..model.estimator import by_label
    from ..model.evaluate import format_table
    from ..model.workflow import Split, TrainSettings, evaluate, load_bundle, save_bundle, train_recordings
    from ..process.calibration import EncoderCalibration, calibrate_recording
    from ..process.dataset import load_cycles
    from .model import _progress_bar
    from .study import GRID_DATA_SEED, StudySettings

    t_start = time.perf_counter()
    epochs, n_train_point, n_other = EFFORT[args.effort]
    multi = not getattr(args, "no_multi", False)
    n_steps = 7 if multi else 6
    out = args.out_dir
    out.mkdir(parents=True, exist_ok=True)
    points = list(dict.fromkeys(args.points))
    grid = StudySettings().grid_points
    m_epochs, m_cycles, m_test_cycles = MULTI_EFFORT[args.effort]
    print(f"== 1/{n_steps} record: coast-down and {len(points)} test points"
          + (f", and the multi-condition model's {len(grid)} grid points and unseen point" if multi else "")
          + f" into {out}/")
    coast = out / "coastdown.mcap"
    _record_once(SimTestBed(mode="coast_down", seed=args.seed), coast, args.quiet)
    raws = []
    for i, (rpm, nm) in enumerate(points):
        cycles = n_train_point if i == 0 else n_other
        path = _raw_name(out, rpm, nm, cycles, args.seed)
        _record_once(SimTestBed(speed_rpm=rpm, load_nm=nm, cycles=cycles, seed=args.seed), path, args.quiet)
        raws.append(path)
    grid_raws = []
    if multi:  # the study's recordings: simulator seed GRID_DATA_SEED (the weights take --seed)
        for (rpm, nm), cycles in [*((p, m_cycles) for p in grid), (MULTI_TEST_POINT, m_test_cycles)]:
            path = _raw_name(out, rpm, nm, cycles, GRID_DATA_SEED)
            if path in raws:  # a test point recorded just now (seed 0, the same length)
                print(f"  {path.name} is a grid point too")
                grid_raws.append(path)
                continue
            _record_once(SimTestBed(speed_rpm=rpm, load_nm=nm, cycles=cycles, seed=GRID_DATA_SEED), path,
                         args.quiet)
            grid_raws.append(path)

    print(f"== 2/{n_steps} calibrate the encoder from the coast-down")
    cal_path = out / "encoder.json"
    if cal_path.exists():
        cal = EncoderCalibration.load(cal_path)
        print(f"  reusing {cal_path}")
    else:
        cal = calibrate_recording(coast)
        cal.save(cal_path)
        err = cal.mark_deg - np.arange(cal.ppr)
        print(f"  {cal_path}: mark errors {err.std():.4f} deg RMS from {cal.revolutions_used} revolutions")

    print(f"== 3/{n_steps} process")
    loaded: dict[Path, tuple[Path, CycleSet]] = {}

    def process_and_load(raw: Path) -> tuple[Path, CycleSet]:
        if raw not in loaded:
            p = _process_once(raw, cal, args.quiet)
            loaded[raw] = (p, load_cycles(p))
        return loaded[raw]

    processed, sets = zip(*[process_and_load(r) for r in raws])
    grid_data = [process_and_load(r) for r in grid_raws]

    print(f"== 4/{n_steps} train RAGD on velocity + acceleration at {points[0][0]:g} rpm {points[0][1]:g} Nm "
          f"({epochs} epochs)")
    train_cs = sets[0]
    settings = TrainSettings(inputs=("alpha", "omega"), epochs=epochs, seed=args.seed, train_cycles=TRAIN_CYCLES,
                             val_cycles=VAL_CYCLES, gap=TEST_FROM - TRAIN_CYCLES - VAL_CYCLES,
                             block_cycles=BLOCK_CYCLES, schedule="rotate", prior=None)
    model_path = out / f"model_va_{args.effort}.json"
    if model_path.exists():
        bundle = load_bundle(model_path)
        split = Split.choose(len(train_cs), settings.train_cycles, settings.val_cycles, settings.gap)
        print(f"  reusing {model_path} (delete it to train anew)")
    else:
        t = train_recordings([train_cs], settings, names=[processed[0].name],
                             progress=_progress_bar(epochs, args.quiet))
        bundle, split = t.trained, t.split
        save_bundle(model_path, bundle)
        print(f"  best epoch {bundle.best_epoch} of {epochs}; wrote {model_path}")
    print(f"  (trained on cycles 0-{TRAIN_CYCLES - 1} in blocks of {BLOCK_CYCLES}, epoch chosen on cycles "
          f"{TRAIN_CYCLES}-{TRAIN_CYCLES + VAL_CYCLES - 1}, scored from cycle {TEST_FROM} on)")

    print(f"== 5/{n_steps} evaluate on unseen cycles")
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
               "best_epoch": bundle.best_epoch,
               "points": [{"rpm": rpm, "nm": nm, "n_cycles": n, "summaries": by_label(summaries)}
                          for (rpm, nm), n, summaries in tables]}
    print("\npaper's target: Pmax within 4 %, angle of Pmax within +-2 deg; COV of Pmax here ~9 %, so the "
          "average cycle already scores ~7-8 % with no cycle-by-cycle information")

    if multi:
        print(f"\n== 6/{n_steps} multi-condition model: RAGD on velocity + acceleration over "
              f"{' '.join(f'{r:g}/{n:g}' for r, n in grid)} rpm/Nm ({m_epochs} epochs), learning on the "
              "lagged inverse (a linear map of speed, acceleration and earlier accelerations)")
        results["multi"] = _multi_stage(args, out, grid, grid_data, m_epochs, bundle, points[0])

    from ..recording.output import OutputKind, atomic_output

    with atomic_output(out / "results.json", overwrite=True, what=OutputKind.RESULTS) as tmp:
        tmp.write_text(json.dumps(results, indent=1))

    print(f"\n== {n_steps}/{n_steps} view")
    _view(args, out, processed[0], bundle, train_cs, split)
    print(f"\ndone in {time.perf_counter() - t_start:.0f} s; results in {out / 'results.json'}; compare "
          "docs/results.md (seed-to-seed spread; `python .ci/check_demo.py` after `make demo`); "
          "docs/tutorial.md has the same steps one by one")
    return 0


def _ragd_line(summary: dict[str, Any]) -> str:
    return (f"{summary['pmax_err_pct']['mean_abs']:.2f} % / {summary['theta_err_deg']['mean_abs']:.2f} deg / "
            f"r {summary['pmax_corr']:.3f}")


def _multi_stage(args: argparse.Namespace, out: Path, grid: Sequence[tuple[float, float]],
                 grid_data: list[tuple[Path, CycleSet]], epochs: int, single: Bundle,
                 single_at: tuple[float, float]) -> dict[str, Any]:
    """Train (or reuse) the study's multi-condition model and score it; returns its results.

    ``grid_data``: (processed path, CycleSet) of every grid point, then of the unseen point;
    ``single``: the single-point bundle (trained at ``single_at``), scored at the unseen point too.
    """
    from dataclasses import replace

    import numpy as np

    from ..model.estimator import EstimatorKind as K
    from ..model.estimator import by_label
    from ..model.evaluate import format_table
    from ..model.workflow import NO_PRIOR, Split, evaluate, load_bundle, save_bundle, train_recordings
    from .model import _progress_bar
    from .study import GRID_DATA_SEED, StudySettings, job_settings

    s = replace(StudySettings(), epochs=epochs)
    settings = job_settings(s, "multi", args.seed)
    paths, sets = [p for p, _ in grid_data[:len(grid)]], [c for _, c in grid_data[:len(grid)]]
    test_path, test_cs = grid_data[len(grid)]
    model_path = out / f"model_multi_{args.effort}.json"
    prior = settings.prior_for(len(sets))
    want_prior = NO_PRIOR if prior is None else prior.value  # as train_bundle records it
    bundle = load_bundle(model_path) if model_path.exists() else None
    if bundle is not None and bundle.provenance.get("prior", NO_PRIOR) != want_prior:
        print(f"  {model_path} was trained on prior {bundle.provenance.get('prior', NO_PRIOR)!r}, not "
              f"{want_prior!r} (an older demo): training anew")
        bundle = None
    if bundle is not None:
        print(f"  reusing {model_path} (delete it to train anew)")
        parts = [Split.choose(len(c), settings.train_cycles, settings.val_cycles, settings.gap) for c in sets]
    else:
        t = train_recordings(sets, settings, names=[p.name for p in paths], progress=_progress_bar(epochs, args.quiet))
        bundle, parts = t.trained, t.parts
        save_bundle(model_path, bundle)
        print(f"  best epoch {bundle.best_epoch} of {epochs}; wrote {model_path}")
    n_train, n_val = (sum(len(getattr(p, k)) for p in parts) for k in ("train", "val"))
    print(f"  (cycles 0-{s.grid_train_per_point - 1} of each point trained in blocks of {s.block_cycles} "
          f"interleaved point by point, epoch chosen on cycles {s.grid_train_per_point}-"
          f"{s.grid_train_per_point + s.grid_val_per_point - 1} of each, velocity scaled by the mean speed; "
          f"recordings at simulator seed {GRID_DATA_SEED}, weight seed {args.seed}: the study's \"multi\" job)")

    trained = " ".join(f"{r:g}/{n:g}" for r, n in grid)
    rpm, nm = MULTI_TEST_POINT
    scored: list[tuple[tuple[float, ...], CycleSet, np.ndarray, str]] = [
        ((rpm, nm), test_cs, np.arange(len(test_cs)), "all cycles (recording not trained on)")]
    scored += [(tuple(p), c, part.test, "unseen cycles of a trained point")
               for p, c, part in zip(grid, sets, parts)]
    points: list[dict[str, Any]] = []
    for (r, n), cs, index, scope in scored:
        summaries, _ = evaluate(bundle, cs, index)
        points.append({"rpm": float(r), "nm": float(n), "n_cycles": int(len(index)), "scope": scope,
                       "summaries": by_label(summaries)})
    unseen = points[0]
    single_summ = by_label(evaluate(single, test_cs, np.arange(len(test_cs)))[0])
    ragd, avg = K.RAGD.label, K.AVERAGE_CYCLE.label
    print(f"\nmulti-condition model (trained at {trained}) at unseen {rpm:g} rpm {nm:g} Nm, "
          f"{unseen['n_cycles']} cycles (all; recording never trained on, inside the trained range)")
    print(format_table(unseen["summaries"], "text"))
    print(f"\nsingle-point model (trained at {single_at[0]:g}/{single_at[1]:g} only, as in the paper) at the same "
          f"{rpm:g} rpm {nm:g} Nm")
    print(format_table(single_summ, "text"))
    print("\nmulti-condition model on the unseen cycles of its trained points "
          "(RAGD mean |Pmax err| / mean |angle err| / Pmax correlation; average cycle beside)")
    for p in points[1:]:
        print(f"  {p['rpm']:g} rpm {p['nm']:g} Nm, {p['n_cycles']} cycles: RAGD {_ragd_line(p['summaries'][ragd])}"
              f"; average cycle {p['summaries'][avg]['pmax_err_pct']['mean_abs']:.2f} % / "
              f"{p['summaries'][avg]['theta_err_deg']['mean_abs']:.2f} deg")
    m_err, s_err = (x[ragd]["pmax_err_pct"]["mean_abs"] for x in (unseen["summaries"], single_summ))
    print(f"\n  at {rpm:g}/{nm:g}: multi-condition RAGD {_ragd_line(unseen['summaries'][ragd])}; single-point "
          f"RAGD {_ragd_line(single_summ[ragd])}"
          + ("; one operating point does not teach the network how the pressure trace changes with speed "
             "and load, a map of them does" if s_err > m_err else ""))
    return {"grid_points": [list(p) for p in grid], "data_seed": GRID_DATA_SEED, "seed": args.seed,
            "recordings": [p.name for p in paths], "unseen_recording": test_path.name,
            "epochs": epochs, "best_epoch": bundle.best_epoch,
            "n_train": int(n_train), "n_val": int(n_val),
            "recording_cycles": [len(c) for c in sets],
            "points": points,
            "single_point_model": {"trained_at": list(single_at), "rpm": rpm, "nm": nm, "n_cycles": int(len(test_cs)),
                                   "scope": "all cycles (recording not trained on)", "summaries": single_summ}}


def _view(args: argparse.Namespace, out: Path, processed: Path, bundle: Bundle, cs: CycleSet, split: Split) -> None:
    """Write the .rrd (processed data, training curves, reconstruction) and spawn where possible."""
    import numpy as np

    from .viewer import open_job_viewer

    words = args.viewer or ["save", str(out / "demo.rrd")]
    # the default .rrd is the demo's own, replaced on every run like its results; a --viewer save
    # FILE the user names is never replaced (the demo has no --overwrite)
    viewer = open_job_viewer(argparse.Namespace(viewer=words, overwrite=args.viewer is None), "crankpress demo",
                             model=True, training=True)
    if viewer is None:
        print("  no viewer (--viewer none)")
        return
    from ..model.predict import reconstruction_arrays
    from ..recording.reader import open_recording
    from ..viz.log_blocks import BlockLogger, log_provenance, provenance_markdown
    from ..viz.log_model import log_reconstruction, log_training

    rec = open_recording(processed)
    listen = viewer.listener(lambda r: BlockLogger(r, batch_s=1e9))
    from .viewer import attach_combustion

    attach_combustion([listen], cs.engine.geometry)  # the Combustion tab, with the processed engine
    for _, _, block in rec.iter_messages():
        listen(block)
    curves = bundle.curves_of()
    viewer.call(log_training, np.arange(1, len(curves["val_rmse_bar"]) + 1), np.square(curves["train_rmse_bar"]),
                np.square(curves["val_rmse_bar"]), bundle.best_epoch)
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
