"""``crankpress batch``: every raw recording of a campaign processed (and predicted) on Dask distributed."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .options import POSITIVE_INT, add_adc_clock_option, add_command, add_input, add_quiet

__all__ = ["add_batch", "run_batch_cmd", "expand_inputs", "warm_worker", "COMMANDS"]

#: Characters that make an argument a glob pattern.
GLOB_CHARS = "*?["


def add_batch(sub: argparse._SubParsersAction) -> None:
    p = add_command(
        sub, "batch", run_batch_cmd,
        help="process a campaign of raw recordings on a Dask cluster, resumable, into MCAP files and a Parquet table",
        description=(
            "Process every raw recording the patterns match as `crankpress process` does (each with its own "
            "recording's engine and chain, the same --encoder / --tooth-calibration / --engine for all), one task "
            "a recording on Dask distributed, and write into OUT:\n"
            "  derived/<path below the campaign's folder>/<name>_processed.mcap  (and <name>_pred.mcap with "
            "--model)\n"
            "  cycles/recording=<key>/part-0.parquet   the campaign table, one row a cycle x cylinder "
            "(pandas.read_parquet(OUT/cycles))\n"
            "  failures.parquet                        the recordings that failed in this run, with why\n"
            "  .crankpress-batch/<key>.json            one manifest a recording, written last\n"
            "  .crankpress-campaign.json               the campaign's folder, which every name above is relative to\n"
            "A recording is skipped when its manifest records the same source, calibration, engine description, "
            "model and crankpress code (version and sources) and its outputs exist: a batch that was stopped is "
            "resumed by running the same command again, which does only the recordings not finished; --force "
            "redoes all. A corrupt, truncated or foreign file fails alone, with its reason in the summary and in "
            "failures.parquet; the exit status is 1 when any recording failed. Files in OUT that this batch did "
            "not write are never replaced."
        ),
        epilog=(
            "quote the patterns, so that crankpress expands them (** matches any depth of folders):\n"
            "  crankpress batch \"recordings/**/*.mcap\" --encoder recordings/encoder.json --out results/\n"
            "on a running scheduler and its workers (every machine sees the files under the same paths):\n"
            "  dask scheduler --host 127.0.0.1 --port 8786 &\n"
            "  dask worker tcp://127.0.0.1:8786 --nthreads 1 &\n"
            "  crankpress batch \"recordings/**/*.mcap\" --out results/ --scheduler tcp://127.0.0.1:8786\n"
            "docs/batch.md has the whole campaign workflow"
        ),
    )
    p.add_argument("patterns", nargs="+", metavar="RECORDING",
                   help="raw recordings (.mcap), or quoted glob patterns of them (\"runs/**/*.mcap\"); files under "
                        "--out are left out")
    p.add_argument("--out", type=Path, required=True, metavar="FOLDER",
                   help="output folder (created; the layout is above); the same folder resumes a batch")
    add_input(p, "--encoder", expects="an encoder calibration .json",
              help="encoder calibration (.json from `crankpress calibrate`) for the encoder recordings")
    add_input(p, "--tooth-calibration", expects="a tooth calibration .json",
              help="learned tooth angles (.json) for the tooth-wheel recordings")
    from .engine import add_engine_option

    add_engine_option(p, "every recording's engine metadata")
    from .model import add_model_option

    add_model_option(p, "also predict every recording with this model (`crankpress train`): <name>_pred.mcap and "
                        "the table's reconstructed_* columns", required=False)
    p.add_argument("--scheduler", default=None, metavar="WHERE",
                   help="local (default: a cluster on this machine, one worker a usable core), local:N (N workers), "
                        "or tcp://HOST:PORT of a running `dask scheduler`")
    p.add_argument("--jobs", type=POSITIVE_INT, default=None, metavar="N",
                   help="N workers on this machine, as `study --jobs`: the same as --scheduler local:N")
    add_adc_clock_option(p)
    p.add_argument("--force", action="store_true", help="redo every recording, also those up to date")
    add_quiet(p, "no progress bar")


def expand_inputs(patterns: list[str], out: Path) -> list[Path]:
    """The recordings ``patterns`` name: each a file, or a glob pattern (``**`` recursive) expanded and
    sorted; a file under ``out`` (an output of an earlier batch) left out; each file once.

    Raises
    ------
    ValueError
        A pattern that matches no file, a path that does not exist or is a folder (says what to give).
    """
    import glob

    found: list[Path] = []
    out_dir = out.resolve()
    for pattern in patterns:
        if any(c in pattern for c in GLOB_CHARS) and not Path(pattern).exists():
            matches = [Path(m) for m in sorted(glob.glob(pattern, recursive=True)) if Path(m).is_file()]
            matches = [m for m in matches if not m.resolve().is_relative_to(out_dir)]
            if not matches:
                raise ValueError(f"{pattern}: no recording matches the pattern outside --out {out} (** matches "
                                 "folders at any depth); check the pattern, and quote it so that the shell does not "
                                 "expand it")
            found.extend(matches)
            continue
        path = Path(pattern)
        if path.is_dir():
            raise ValueError(f"{pattern}: a folder; give the recordings in it as a quoted pattern, e.g. "
                             f"\"{path / '**' / '*.mcap'}\"")
        if not path.exists():
            raise FileNotFoundError(2, "no such file", pattern)
        found.append(path)
    unique: dict[Path, Path] = {}
    for p in found:
        unique.setdefault(p.resolve(), p)
    return list(unique.values())


def warm_worker() -> None:
    """What a batch worker runs once before its first task: a few simulated cycles of an encoder and of
    a tooth-wheel recording processed in a temporary folder, so that the chain's numba kernels are
    loaded from the on-disk cache (or compiled, once) before a recording is timed."""
    import tempfile

    from ..acquire.capture import record
    from ..acquire.sim.teeth_source import SimTeethSource
    from ..acquire.sim.testbed import SimTestBed
    from ..process.offline import process_file

    with tempfile.TemporaryDirectory(prefix="crankpress-batch-warm-") as tmp:
        d = Path(tmp)
        record(SimTestBed(speed_rpm=1000, load_nm=10, cycles=4, seed=0), d / "enc.mcap", progress=False)
        record(SimTeethSource(SimTestBed(speed_rpm=1000, load_nm=10, cycles=4, seed=0)), d / "teeth.mcap",
               progress=False)
        for name in ("enc", "teeth"):
            process_file(d / f"{name}.mcap", d / f"{name}_p.mcap")


def run_batch_cmd(args: argparse.Namespace) -> int:
    from ..progress import starting

    out: Path = args.out
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out}: a file; give a folder (created if missing)")
    if args.jobs is not None:
        if args.scheduler is not None and args.scheduler != f"local:{args.jobs}":
            raise ValueError(f"--jobs {args.jobs}: the workers of a cluster on this machine, and --scheduler "
                             f"{args.scheduler} says where else they are; give one of them (--jobs N is --scheduler "
                             "local:N)")
        args.scheduler = f"local:{args.jobs}"
    elif args.scheduler is None:
        args.scheduler = "local"
    inputs = expand_inputs(args.patterns, out)
    from ..progress import files_phrase

    starting(f"batch: {files_phrase(inputs)} into {out} ({args.scheduler})")
    import functools

    from tqdm import tqdm

    from ..process.batch import format_batch_summary, run_batch

    predict, model_names = None, []
    if args.model is not None:
        from ..model.predict import write_predictions
        from ..model.workflow import load_bundle
        from .model import model_files

        load_bundle(args.model)  # a damaged model: one error now, not a failure of every recording
        predict, model_names = write_predictions, model_files(args.model)
    summary = run_batch(inputs, out, encoder=args.encoder, tooth_calibration=args.tooth_calibration,
                        engine=args.engine, engine_override=args.engine_override, model=args.model,
                        model_files=model_names, predict=predict, scheduler=args.scheduler, force=args.force,
                        progress=not args.quiet, warm=warm_worker, debug=args.debug, adc_clock_ppm=args.adc_clock_ppm,
                        echo=functools.partial(tqdm.write, file=sys.stdout))
    print(format_batch_summary(summary, out))
    return 0 if summary.ok else 1


COMMANDS = (add_batch,)
