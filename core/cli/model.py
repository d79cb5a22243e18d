"""Command-line front ends of the model stage: train, evaluate, predict."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, TextIO

from ..recording.output import PREDICTED_TAG
from .engine import add_engine_option, engine_override, resolve_for
from .options import (
    NON_NEGATIVE_INT,
    POSITIVE_FLOAT,
    POSITIVE_INT,
    SEED,
    _ExpandGlobs,
    add_command,
    add_input,
    add_inputs,
    add_output,
    add_overwrite,
    add_quiet,
    add_write_options,
    beside_input,
)

if TYPE_CHECKING:
    import numpy as np

    from ..model.workflow import Bundle, EstimatorKey, Training, TrainSettings
    from ..process.dataset import CycleSet

#: Summaries of one recording (or pooled): method -> :func:`crankpress.model.evaluate.summarise` dict.
Summaries = dict["EstimatorKey", dict[str, Any]]

PAPER_NOTE = ("paper (Bennett et al. 2017), trained at 1000 rpm 10 Nm: synthesised acceleration 5.3 % / "
              "1.7 deg;\n  measured acceleration within ~10 % / +-2 deg; target 4 % / +-2 deg")


def _inputs(text: str) -> tuple[str, ...]:
    from ..model.workflow import INPUTS  # here, not at import: `crankpress view` imports this module

    names = tuple(n.strip() for n in text.split(",") if n.strip())
    bad = [n for n in names if n not in INPUTS]
    if bad or not names:
        raise argparse.ArgumentTypeError(f"inputs must be a comma list of {', '.join(INPUTS)}; got {text!r}")
    return names


def _seeds(text: str) -> tuple[int, ...]:
    """``--seeds 0,1,2``: a comma list of seeds (each as ``--seed`` takes it)."""
    seeds = tuple(SEED(x) for x in text.split(",") if x.strip())
    if not seeds:
        raise argparse.ArgumentTypeError(f"seeds must be a comma list of whole numbers >= 0, e.g. 0,1,2; got {text!r}")
    return seeds


def _prior_choices() -> tuple[str, ...]:
    from .model_defaults import PRIOR_CHOICES

    return PRIOR_CHOICES


def _method_spellings() -> tuple[str, ...]:
    """How ``--method`` and ``train --default`` spell the estimators (:attr:`EstimatorKind.cli`)."""
    from .model_defaults import METHOD_SPELLINGS

    return METHOD_SPELLINGS


def add_method_option(parser: argparse.ArgumentParser) -> None:
    """``--method METHOD``: the estimator of the model a command uses instead of its default model
    (``predict``, ``evaluate``, ``view``); one the model does not have is refused, naming those it has."""
    parser.add_argument("--method", default=None, metavar="METHOD",
                        help=f"the model's estimator to use: one of {', '.join(_method_spellings())} that it has "
                             "(default: the model's default, chosen by train on the validation cycles)")


def add_train(sub: argparse._SubParsersAction) -> None:
    from . import model_defaults as D

    p = add_command(
        sub, "train", run_train,
        help="train the NARX network by RAGD (and the baselines) on one or more processed recordings",
        description=(
            "Train the NARX network that reconstructs the merged cylinder pressure from crank "
            "kinematics, fully recurrently with RAGD (the network's own outputs fed back during "
            "training). The first --train-cycles cycles are presented in blocks, one block per "
            "epoch, the next --val-cycles choose the best epoch (closed loop), and the remaining, "
            "unseen cycles score the model beside five baselines: teacher-forced training of "
            "the same network, the physical inverse of the torque equation, the training "
            "set's average cycle, an inverse model (pressure regressed on angle, speed, "
            "acceleration and jerk by least squares) and the lagged inverse (first order, with "
            "earlier accelerations; the prior of --prior lagged). Several recordings (operating points) are each "
            "split so, their training blocks interleaved and the velocity scaled by the mean speed. Writes "
            "MODEL.json/.npz (+ baselines and curves), plain data, with the trained speed and load range."
        ),
        epilog=(
            "examples:\n"
            "  crankpress train recordings/nominal_processed.mcap -o models/va\n"
            "  crankpress train recordings/nominal_processed.mcap --schedule repeat --train-cycles 10 -o models/paper\n"
            "  crankpress train recordings/nominal_processed.mcap --inputs alpha_synth --hidden 8 -o models/s8\n"
            "  crankpress train rec/p1000_10.mcap rec/p1000_20.mcap rec/p1600_10.mcap rec/p1600_20.mcap -o models/map\n"
            "  crankpress train 'rec/p*_processed.mcap' --holdout-point rec/p1300_15_processed.mcap -o models/map"
        ),
    )
    add_inputs(p, "files", expects="a processed .mcap recording",
               help="processed recordings (from `crankpress process`), each one operating point; several "
                    "files or a quoted glob pattern train one model across them")
    add_output(p, "model stem (writes STEM.json, STEM.npz, ...; an existing folder: that name inside it; "
                  "default: beside the first recording, "
                  f"x.mcap -> {default_output_stem(Path('x.mcap')).as_posix()}.json, ...)")
    add_overwrite(p)
    p.add_argument("--holdout-point", type=Path, default=None, metavar="FILE",
                   help="with three or more recordings: one of them that is not trained on; its first "
                        "--val-cycles cycles join the validation cycles that choose the epoch (default: none)")
    p.add_argument("--driveline", choices=D.DRIVELINE_CHOICES, default=D.DRIVELINE,
                   help="with the lagged-inverse prior and every cylinder indicated: identify the driveline "
                        "from the training cycles' torque balance and use it where its mode lies near the "
                        "trained firing frequencies (identify, the default), or never (none); nonlinear: where the "
                        "linear one is not used, also fit a dual-mass-flywheel coupling (lash, stop, friction; needs "
                        "the recordings' brake torque) and use it where it explains the torque; docs/model.md")
    p.add_argument("--inputs", type=_inputs, default=("alpha", "omega"),
                   help="exogenous inputs: alpha (processed acceleration), omega (speed), alpha_synth "
                        "(synthesised from measured pressure), phase_sin and phase_cos (where in the firing "
                        "interval a sample lies, from the crank angle; docs/model.md); default alpha,omega")
    p.add_argument("--hidden", type=POSITIVE_INT, default=D.HIDDEN,
                   help="hidden neurons (default %(default)s)")
    p.add_argument("--input-delay", type=NON_NEGATIVE_INT, default=D.INPUT_DELAY,
                   help="input delays d (default %(default)s)")
    p.add_argument("--output-delay", type=POSITIVE_INT, default=D.OUTPUT_DELAY,
                   help="fed-back output delays l (default %(default)s)")
    p.add_argument("--epochs", type=POSITIVE_INT, default=D.EPOCHS, help="epochs (default %(default)s)")
    chosen = "; without --train-cycles, --val-cycles and --gap a recording too short for the default gets a split " \
             "that fits (docs/model.md)"
    p.add_argument("--train-cycles", type=POSITIVE_INT, default=None,
                   help=f"training cycles (default {D.SPLIT_CYCLES[0]}{chosen}); with --schedule "
                        "repeat they are the one block of every epoch")
    p.add_argument("--schedule", choices=("repeat", "rotate"), default=D.SCHEDULE,
                   help="rotate: epoch e presents block e mod n_blocks of the training cycles, blocks "
                        "of --block-cycles; repeat: the same block every epoch (the paper's protocol, with "
                        "--train-cycles 10); default %(default)s; see docs/results.md for both")
    p.add_argument("--block-cycles", type=POSITIVE_INT, default=D.BLOCK_CYCLES,
                   help="cycles per block with --schedule rotate (default %(default)s)")
    p.add_argument("--val-cycles", type=POSITIVE_INT, default=None,
                   help="validation cycles for epoch selection and the best row of the table (default "
                        f"{D.SPLIT_CYCLES[1]}, see --train-cycles)")
    p.add_argument("--gap", type=NON_NEGATIVE_INT, default=None,
                   help="cycles left out between validation and the unseen test cycles (default "
                        f"{D.SPLIT_CYCLES[2]}, see --train-cycles)")
    p.add_argument("--mu", type=POSITIVE_FLOAT, default=D.MU,
                   help="RAGD normalisation constant mu, of V and W (default %(default)s)")
    p.add_argument("--seed", type=SEED, default=D.SEED,
                   help="weight initialisation seed (default %(default)s)")
    p.add_argument("--prior", choices=_prior_choices(), default="auto",
                   help="what the network learns on: none (the network alone, the paper's model), lagged (a "
                        "regression on the accelerations 2-90 deg earlier, first order or, across three or more "
                        "points where it pays, nonlinear in them, is fitted first and the network learns its "
                        "residual; far better across operating points, docs/model.md) or auto "
                        "(both: the network on the lagged prior and the network alone, each a row; the default "
                        "model is chosen among them and the baselines, see --default); default %(default)s")
    p.add_argument("--default", choices=("auto", *_method_spellings()), default="auto", metavar="METHOD",
                   help="the estimator predict writes (and evaluate and view use): auto (the best on the validation "
                        "cycles; with several recordings and no --holdout-point among those that model speed "
                        "between the trained points: RAGD on its prior and the lagged inverse; docs/model.md) or "
                        f"one trained: {', '.join(_method_spellings())}; default %(default)s")
    p.add_argument("--no-baselines", action="store_true",
                   help="train RAGD only (and RAGD alone beside it, by --prior auto)")
    add_engine_option(p, "the processed recording's engine (synthesised acceleration, physical inverse)")
    add_quiet(p)
    from .viewer import add_viewer_argument

    add_viewer_argument(p)


def _progress_bar(total: int, quiet: bool) -> Callable[[str, int, float, float], None]:
    from ..progress import bar as progress_bar

    bars: dict[str, Any] = {}

    def progress(method: str, epoch: int, train_rmse: float, val_rmse: float) -> None:
        bar = bars.get(method)
        if bar is None:
            bar = bars[method] = progress_bar(total, f"training {method:>14}", "epochs", quiet=quiet)
        bar.update(1)
        bar.set_postfix(train_rmse_bar=f"{train_rmse:.3f}", val_rmse_bar=f"{val_rmse:.3f}")
        if epoch == total:
            bar.close()

    return progress


def _holdout_index(args: argparse.Namespace, files: Sequence[Path]) -> int | None:
    if args.holdout_point is None:
        return None
    if len(files) < 3:
        raise ValueError(f"--holdout-point {args.holdout_point}: needs three or more recordings (at least two to "
                         f"train on), got {len(files)}; give more recordings, or leave --holdout-point out")
    same = [i for i, f in enumerate(files) if f.resolve() == args.holdout_point.resolve()]
    if not same:
        raise ValueError(f"--holdout-point {args.holdout_point}: not one of the recordings given "
                         f"({', '.join(str(f) for f in files)}); name one of them")
    return same[0]


def train_settings(args: argparse.Namespace) -> TrainSettings:
    """The :class:`~crankpress.model.workflow.TrainSettings` of ``crankpress train``'s options."""
    from ..model.workflow import AUTO_PRIOR, TrainSettings, parse_prior

    return TrainSettings(inputs=args.inputs, hidden=args.hidden, input_delay=args.input_delay,
                         output_delay=args.output_delay, epochs=args.epochs, train_cycles=args.train_cycles,
                         val_cycles=args.val_cycles, gap=args.gap, block_cycles=args.block_cycles,
                         schedule=args.schedule, mu=args.mu, seed=args.seed,
                         prior=AUTO_PRIOR if args.prior == AUTO_PRIOR else parse_prior(args.prior),
                         baselines=not args.no_baselines, holdout=_holdout_index(args, list(args.files)),
                         default=args.default, driveline=args.driveline)


#: Derivative terms RAGD updates per second on one core, (l + 1) n (m + 1) per sample: measured
#: 6.3e8 (m = 384) to 8.5e8 (m = 24) on the development machine; the estimate takes the lower end.
RAGD_TERMS_PER_S = 5e8
#: Longest training ``train`` starts (above it the sizes are refused, naming the options), s.
MAX_TRAINING_S = 24 * 3600.0
#: Samples per engine cycle the estimate assumes: the 1 deg grid of ``process`` (default --step).
SAMPLES_PER_CYCLE = 720


def training_cost(args: argparse.Namespace) -> tuple[float, float]:
    """``(seconds, bytes)`` that RAGD training with ``args``'s sizes will take, estimated before
    any file is read: closed-loop training carries the derivatives of the last ``l + 1``
    outputs by every weight, ``(l + 1) n (m + 1)`` numbers (n regressors, m hidden), updated
    at every sample of the ``epochs x cycles per epoch x 720`` presented."""
    n_inputs = len(args.inputs)
    n = 1 + n_inputs * (args.input_delay + 1) + args.output_delay
    terms = (args.output_delay + 1) * n * (args.hidden + 1)
    from ..model.workflow import DEFAULT_SPLIT

    train = DEFAULT_SPLIT[0] if args.train_cycles is None else args.train_cycles  # a chosen split: at most that
    per_epoch = train if args.schedule == "repeat" else min(args.block_cycles, train)
    seconds = args.epochs * per_epoch * SAMPLES_PER_CYCLE * terms / RAGD_TERMS_PER_S
    return seconds, 3 * 8.0 * terms  # the derivatives, their previous values and the sums of an epoch


def check_training_cost(args: argparse.Namespace) -> None:
    """Refuse sizes (--hidden, --input-delay, --output-delay, --epochs ...) whose training would
    take more than :data:`MAX_TRAINING_S` or more than half the machine's memory, naming the
    options and the estimate; warn (one line) above an hour."""
    import os

    seconds, nbytes = training_cost(args)
    sizes = (f"--hidden {args.hidden}, --input-delay {args.input_delay}, --output-delay {args.output_delay}, "
             f"--epochs {args.epochs}")
    try:
        memory = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        memory = 0
    if memory and nbytes > memory / 2:
        raise ValueError(f"{sizes}: the training derivatives would take about {nbytes / 2**30:.1f} GiB, more than "
                         f"half of this machine's {memory / 2**30:.1f} GiB; use a smaller --hidden or fewer delays")
    if seconds > MAX_TRAINING_S:
        raise ValueError(f"{sizes}: the training would take about {seconds / 3600:.0f} h (estimated at "
                         f"{RAGD_TERMS_PER_S:.0e} derivative terms per s), more than {MAX_TRAINING_S / 3600:.0f} h; "
                         "use a smaller --hidden, fewer delays or fewer --epochs")
    if seconds > 3600:
        print(f"note: {sizes}: the training will take about {seconds / 3600:.1f} h")


#: The default names' tags: ``x.mcap`` -> model ``x_model.json`` (train), ``x_pred.mcap`` (predict).
MODEL_TAG = "_model"


def default_output_stem(first: Path) -> Path:
    """``train``'s default model stem: beside its first recording, ``x.mcap`` -> ``x_model``
    (the bundle's main file ``x_model.json``)."""
    from ..recording.output import OutputKind, default_output

    return default_output(first, OutputKind.MODEL, MODEL_TAG).with_suffix("")


def run_train(args: argparse.Namespace) -> int:
    from ..progress import files_phrase, starting

    files = list(args.files)
    if args.output is None:
        args.output = default_output_stem(files[0])
    elif args.output.is_dir():  # -o models: the default stem inside it (it wrote models.json beside the folder)
        args.output = args.output / default_output_stem(files[0]).name
    starting(f"training the model {args.output} on {files_phrase(files)}")
    from ..model.io import bundle_paths
    from ..model.multi import VALIDITY_KEY, evaluate_points
    from ..model.workflow import PRIORS, check_distinct, save_bundle, train_recordings, validation_of
    from ..process.dataset import load_cycles
    from ..recording.output import OutputKind, check_output

    check_distinct(files)
    check_training_cost(args)
    settings = train_settings(args)
    for path in bundle_paths(args.output):
        check_output(path, inputs=tuple(files), overwrite=args.overwrite, what=OutputKind.MODEL)
    from ..recording.output import declare_output
    from .viewer import check_viewer_save

    for path in bundle_paths(args.output):
        declare_output(path, "model file")
    check_viewer_save(args)
    sets = [cycles_with_engine(args, load_cycles(f)) for f in files]

    def announce(t: Training) -> None:
        print_split(files, t, args.inputs)
        if t.prior is not None:
            print(f"RAGD learns on a prior:\n  {PRIORS[t.prior]}"
                  + ("\n  and RAGD alone beside it: the same network without the prior" if settings.alone else ""))

    t = train_recordings(sets, settings, names=[f.name for f in files], progress=_progress_bar(args.epochs, args.quiet),
                         announce=announce)
    bundle = t.trained
    path = save_bundle(args.output, bundle, sources=tuple(files), overwrite=args.overwrite)
    show_training(args, bundle, sets[0], t.parts[0].test, path.stem)
    print(f"\nwrote {path} (best epoch {bundle.best_epoch} of {args.epochs}); "
          f"{validity_text(bundle.provenance[VALIDITY_KEY])}")
    from ..model.workflow import DRIVELINE_KEY, PRIOR_FORM_KEY, driveline_text, prior_form_text
    from ..wording import fit

    for line in (driveline_text(bundle.provenance.get(DRIVELINE_KEY)),
                 prior_form_text(bundle.provenance.get(PRIOR_FORM_KEY))):
        if line is not None:
            print(fit(line))
    per_point, pooled = evaluate_points(bundle, sets, [p.test for p in t.parts])
    print_point_tables(files, sets, [len(p.test) for p in t.parts], "unseen", per_point, pooled, "text",
                       validation=validation_of(bundle))
    print(best_text(validation_of(bundle), bundle.default))
    print(default_text(bundle))
    print(PAPER_NOTE)
    print_map_check(bundle)
    return 0


def print_map_check(bundle: Bundle) -> None:
    """The model's leave-one-point-out table and where to measure next
    (:func:`crankpress.model.map_check.map_check_lines`), after a blank line."""
    from ..model.map_check import MAP_CHECK_KEY, map_check_lines

    print("\n" + "\n".join(map_check_lines(bundle.provenance.get(MAP_CHECK_KEY))))


def default_text(bundle: Bundle) -> str:
    """The line of ``train`` naming the default model, why, and how to choose another."""
    from ..model.workflow import DEFAULT_KEY
    from ..wording import fit

    doc = bundle.provenance.get(DEFAULT_KEY, {})

    value, other = doc.get("value"), doc.get("runner_up_value")
    digits = 3  # as many as tell the two apart (0.1637 % against 0.1642 %, not 0.164 % against 0.164 %)
    while digits < 6 and isinstance(value, (int, float)) and isinstance(other, (int, float)) and value != other \
            and f"{value:.{digits}g}" == f"{other:.{digits}g}":
        digits += 1

    def score(v: Any) -> str:
        return "-" if v is None else f"{v:.{digits}g} %"

    against = "" if doc.get("runner_up") is None else \
        f" against {score(other)} of the next, {doc['runner_up']}"
    return fit(f"default model (predict writes it): {doc.get('method')} ({score(doc.get('value'))} on the "
               f"validation cycles{against}): {doc.get('reason')}; choose another with --default METHOD, or "
               "write another with `crankpress predict --method METHOD`")


def print_split(files: Sequence[Path], t: Training, inputs: Sequence[str]) -> None:
    """How a :class:`~crankpress.model.workflow.Training`'s recordings were split."""
    from ..model.workflow import CHOSEN_NOTE
    from ..process.dataset import pitch_note
    from ..wording import fit

    if len(files) == 1:
        print(f"{files[0]} ({test_point_text(t.cycles)}); inputs {', '.join(inputs)}")
        print(t.split.describe(len(t.cycles)))
    else:  # a row per recording: its cycles as Split.describe counts them
        names = [f"{f} ({test_point_text(c)})" + (", held out" if i == t.holdout else "")
                 for i, (f, c) in enumerate(zip(files, t.sets, strict=True))]
        heads = ("usable", "training", "validation", "gap", "unseen test")
        w = max(len(n) for n in ["recording", *names])
        print("recording".ljust(w) + "".join(f"  {h}" for h in heads) + " cycles")
        for name, c, part in zip(names, t.sets, t.parts, strict=True):
            gap = len(c) - len(part.train) - len(part.val) - len(part.test)
            counts = (len(c), len(part.train), len(part.val), gap, len(part.test))
            print(name.ljust(w) + "".join(f"  {v:>{len(h)}}" for v, h in zip(counts, heads, strict=True)))
    pairs = enumerate(zip(t.sets, t.parts, strict=True))
    if any(part.departs(len(c), held_out=i == t.holdout) for i, (c, part) in pairs):
        print(f"  {CHOSEN_NOTE}")
    notes = dict.fromkeys(note for note in map(pitch_note, t.sets) if note is not None)
    for note in notes:
        print(fit(f"note: {note}"))
    if len(files) > 1:
        print(f"{len(files)} operating points: training on {len(t.split.train)} cycles in interleaved blocks, "
              f"validating on {len(t.split.val)};\n  inputs {', '.join(inputs)}; velocity scaled by the mean speed")


def validity_text(validity: dict[str, Any]) -> str:
    """``trained at 1000-1600 rpm, 10-20 Nm``."""
    lo, hi = validity["speed_rpm"]
    load = validity.get("load_nm")
    from ..wording import span

    loads = "load unknown" if not load else f"{span(load[0], load[1], 'g')} Nm"
    return f"trained at {span(lo, hi)} rpm, {loads}"


def print_point_tables(files: Sequence[str | Path], sets: Sequence[CycleSet], counts: Sequence[int],
                       which: str | Sequence[str], per_point: Sequence[Summaries], pooled: Summaries | None, fmt: str,
                       head: str = "", flagged: Sequence[int] | None = None,
                       validation: dict[EstimatorKey, float | None] | None = None) -> None:
    """A table per recording (its operating point and scored cycle count, and how many of them
    lie outside the model's validity range when ``flagged`` says), then the pooled one; with
    ``validation`` (:func:`~crankpress.model.workflow.validation_of`) each table has its column
    and marks the best row on the validation cycles."""
    from ..model.evaluate import format_table
    from ..wording import fit, plural

    for i, (f, cs, n, summ) in enumerate(zip(files, sets, counts, per_point, strict=True)):
        label = which if isinstance(which, str) else which[i]
        outside = f", {flagged[i]} of them outside the model's validity range (see the warning)" \
            if flagged is not None and flagged[i] else ""
        scored = f"all {plural(n, 'cycle')}" if label == "all" else plural(n, f"{label} cycle")
        print(fit(f"{head}{Path(f).name} ({test_point_text(cs)}): {scored}{outside}"))
        print(format_table(summ, fmt, validation=validation))
    if len(files) > 1:
        if pooled is None:
            print("pooled: not shown (the recordings indicate different cylinders)")
        else:
            print(f"pooled over {len(files)} recordings: {plural(sum(counts), 'cycle')}")
            print(format_table(pooled, fmt, validation=validation))


def best_text(validation: dict[EstimatorKey, float | None] | None, default: EstimatorKey | None = None,
              which: str = "the default model") -> str:
    """``best on the validation cycles: lagged inverse (0.14 %); the default model RAGD: 6.21 %``
    (the :data:`~crankpress.model.evaluate.RANK_FIGURE`, mean abs Pmax error), or why no row is marked.
    ``default``: the model in use (None: RAGD), named ``which``."""
    from ..model.estimator import EstimatorKind, label_of
    from ..model.evaluate import best_method

    default = EstimatorKind.RAGD if default is None else default
    if validation is None:
        return ("best row: not marked (the model stores no validation scores: trained by an older crankpress; "
                "retrain it to have them)")
    best = best_method(validation)
    if best is None:
        return "best row: not marked (no method has a finite score on the validation cycles)"
    line = f"best on the validation cycles: {label_of(best)} ({validation[best]:.2f} %)"
    value = validation.get(default)
    if best == default:
        return line + f", {which}"
    value_text = "-" if value is None else f"{value:.2f} %"
    return line + f"; {which} {label_of(default)}: {value_text}"


def warn_outside(bundle: Bundle, cs: CycleSet, name: str, *, file: TextIO | None = None) -> np.ndarray:
    """Print on stderr why cycles of ``cs`` lie outside the model's validity range; returns the flags."""
    from ..model.multi import outside_range, validity_of

    validity = validity_of(bundle)
    flags, reasons = outside_range(validity, cs)
    for r in reasons:
        assert validity is not None  # no reasons without a range
        from ..wording import fit

        print(fit(f"warning: {name}: {r}; the model was {validity_text(validity)} and may be far off there"),
              file=file or sys.stderr)
    return flags


def note_unchecked(bundle: Bundle, model: Path, *, file: TextIO | None = None) -> None:
    """A note on stderr when the model records no training engine or crank signal (not checked)."""
    from ..model.multi import unchecked_note, validity_of

    note = unchecked_note(validity_of(bundle))
    if note is not None:
        print(f"note: {model.name}: {note}", file=file or sys.stderr)


def cycles_with_engine(args: argparse.Namespace, cs: CycleSet) -> CycleSet:
    """The CycleSet with the engine of ``--engine`` (else its own; a stderr warning when none)."""
    desc, note = resolve_for(cs.metadata, engine_override(args, cs.metadata))
    return cs.with_engine(desc, note)


def test_point_text(cs: CycleSet) -> str:
    """``1000 rpm, 10 Nm`` from the recording's test point; the speed measured from the cycles
    (revolutions per time) when the recording does not say, the load ``? Nm`` then."""
    from ..conventions import speed_over_angle_rpm

    tp = cs.metadata.get("test_point", {}) or {}
    speed = tp.get("speed_rpm")
    if speed is None:
        speed_text = f"{float(speed_over_angle_rpm(cs.omega_rad_s.ravel())):.0f} rpm measured"
    else:
        speed_text = f"{speed:g} rpm"
    load = tp.get("load_nm")
    return f"{speed_text}, {'?' if load is None else format(load, 'g')} Nm"


def show_training(args: argparse.Namespace, bundle: Bundle, cs: CycleSet, index: np.ndarray, name: str) -> None:
    """Training curves and the test cycles' reconstruction in the viewer (if one is asked for)."""
    import numpy as np

    from .viewer import open_job_viewer

    viewer = open_job_viewer(args, name, model=True, training=True, timeline="epoch")
    if viewer is None:
        return
    from ..model.predict import reconstruction_arrays
    from ..viz.log_model import log_reconstruction, log_training

    curves = bundle.curves_of()
    epochs = np.arange(1, len(curves["val_rmse_bar"]) + 1)
    viewer.call(log_training, epochs, np.square(curves["train_rmse_bar"]), np.square(curves["val_rmse_bar"]),
                bundle.best_epoch)
    viewer.call(log_reconstruction, **reconstruction_arrays(bundle, cs, index=index))
    viewer.close()


def add_evaluate(sub: argparse._SubParsersAction) -> None:
    p = add_command(
        sub, "evaluate", run_evaluate,
        help="score a trained model and its baselines on a processed recording",
        description=(
            "Reconstruct the pressure of every cycle of a processed recording closed loop and "
            "score it per cycle and cylinder: Pmax error (%), angle-of-Pmax error (deg) and "
            "pressure MSE from 30 deg before to 60 deg after firing TDC, as mean (bias), mean "
            "of absolute values and 2 sigma, plus the correlation of reconstructed and measured "
            "Pmax over cycles and the mean absolute error of the net IMEP (bar, %) and of MFB50 "
            "(deg) per cylinder cycle. On the recording the model was trained on, only the unseen "
            "(test) cycles are scored."
        ),
        epilog=("examples:\n  crankpress evaluate --model models/va.json recordings/p1500_processed.mcap\n"
                "  crankpress evaluate --model models/map.json rec/p1300_15.mcap rec/p1000_10.mcap"),
    )
    add_model_option(p, "model JSON (from `crankpress train`)", required=True)
    add_recordings(p, "processed recordings (or a quoted glob pattern): a table per recording, then the pooled one")
    add_method_option(p)
    p.add_argument("--markdown", action="store_true", help="print the table as markdown")
    add_engine_option(p, "the processed recording's engine")
    add_quiet(p)


def scored_index(bundle: Bundle, cs: CycleSet) -> tuple[np.ndarray, str]:
    """Indices of the cycles to score: all, or only unseen ones on a training recording
    (for a model of several recordings: the cycles of that recording it neither trained nor
    validated on)."""
    import numpy as np

    prov = bundle.provenance
    sha = cs.metadata.get("provenance", {}).get("source_sha256")
    entries = prov.get("recordings") or [prov]
    entry = next((e for e in entries if sha and e.get("recording_source_sha256") == sha), None)
    if entry is None:
        return np.arange(len(cs)), "all"
    seen = set(entry.get("train_cycles", [])) | set(entry.get("val_cycles", []))
    return np.array([i for i, c in enumerate(cs.cycles) if int(c) not in seen], dtype=int), "unseen"


def run_evaluate(args: argparse.Namespace) -> int:
    from ..progress import bar, files_phrase, starting

    starting(f"evaluating {args.model} on {files_phrase(args.files)}")
    from ..model.multi import evaluate_points
    from ..model.workflow import load_bundle, validation_of
    from ..process.dataset import load_cycles

    bundle = load_bundle(args.model)
    method = bundle.method(args.method, what=f"the model {args.model}")
    sets = []
    from ..model.multi import grid_difference

    with bar(len(args.files), "reading", "recordings", quiet=args.quiet) as shown:
        for f in args.files:
            sets.append(cycles_with_engine(args, load_cycles(f)))
            if (grid := grid_difference(bundle, sets[-1])) is not None:
                raise ValueError(f"{args.model}, {f}: {grid}")
            shown.update(1)
    scored = [scored_index(bundle, cs) for cs in sets]
    note_unchecked(bundle, args.model)
    flags = [warn_outside(bundle, cs, f.name) for f, cs in zip(args.files, sets, strict=True)]
    from ..model.multi import untrained_text
    from ..wording import fit

    for f, cs in zip(args.files, sets, strict=True):
        text = untrained_text(bundle.provenance, cs, band=False)
        if text is not None:
            print(fit(f"warning: {f.name}: {text}"), file=sys.stderr)
    per_point, pooled = evaluate_points(bundle, sets, [i for i, _ in scored])
    print_point_tables(list(args.files), sets, [len(i) for i, _ in scored], [w for _, w in scored], per_point,
                       pooled, "markdown" if args.markdown else "text", head=f"{args.model.name} on ",
                       flagged=[int(fl[i].sum()) for fl, (i, _) in zip(flags, scored, strict=True)],
                       validation=validation_of(bundle))
    print(best_text(validation_of(bundle), method,
                    "the default model" if args.method is None else f"the method asked for (--method {args.method})"))
    print(PAPER_NOTE)
    return 0


def add_model_info(sub: argparse._SubParsersAction) -> None:
    p = add_command(
        sub, "model-info", run_model_info,
        help="what a trained model was trained on, its leave-one-point-out table and where to measure next",
        description=(
            "Print a trained model's recordings, its trained speed and load range, the best method on the "
            "validation cycles and, from several recordings, the leave-one-point-out table of its prior and the "
            "operating points where an added recording would help most (docs/model.md, \"Where to measure "
            "next\"), as `crankpress train` printed them."
        ),
        epilog="examples:\n  crankpress model-info --model models/map.json",
    )
    add_model_option(p, "model JSON (from `crankpress train`)", required=True)


def run_model_info(args: argparse.Namespace) -> int:
    from ..model.multi import VALIDITY_KEY
    from ..model.workflow import load_bundle, validation_of
    from ..wording import fit

    bundle = load_bundle(args.model)
    prov = bundle.provenance
    held = prov.get("holdout_point")
    recs = prov.get("recordings")
    if isinstance(held, str) and isinstance(recs, list) and all(isinstance(r, dict) for r in recs):
        trained = ", ".join(str(r.get("recording")) for r in recs if r.get("role") != "holdout")
        print(fit(f"{args.model}: trained on {trained}; held out (validation only): {held}"))
    else:
        print(fit(f"{args.model}: trained on {prov.get('recording', 'unknown recordings')}"))
    if prov.get(VALIDITY_KEY):
        print(f"  {validity_text(prov[VALIDITY_KEY])}")
    print(best_text(validation_of(bundle)))
    print_map_check(bundle)
    return 0




def add_predict(sub: argparse._SubParsersAction) -> None:
    p = add_command(
        sub, "predict", run_predict,
        help="write the reconstructed pressure and its cycle metrics into a derived MCAP",
        description=(
            "Run a trained model closed loop over processed recordings and write, per recording, a new "
            "MCAP with the reconstructed merged pressure (/model/merged) and its per-cycle metrics "
            "(/model/cycles: Pmax, angle of Pmax, net IMEP and MFB50 per cylinder), beside the measured ones. With one "
            "recording -o is the output file; with several -o is a folder "
            f"that receives STEM{PREDICTED_TAG}.mcap for each STEM.mcap; without -o each STEM{PREDICTED_TAG}.mcap "
            "is written beside its STEM.mcap. A cycle outside the model's "
            "trained speed (or load) range is flagged by a Marker on /events (kind outside_validity) "
            "and a warning on stderr."
        ),
        epilog=("examples:\n  crankpress predict --model models/va.json recordings/nominal_processed.mcap "
                "-o recordings/nominal_pred.mcap\n"
                "  crankpress predict --model models/map.json rec/p1300_15.mcap rec/p1700_15.mcap -o rec/pred"),
    )
    add_model_option(p, "model JSON (from `crankpress train`)", required=True)
    add_recordings(p, "processed recordings (or a quoted glob pattern)")
    add_method_option(p)
    from ..recording.output import OutputKind

    add_write_options(p, "output MCAP (one recording) or folder (several; created if missing); "
                         f"{beside_input(OutputKind.RECORDING, PREDICTED_TAG, 'x_processed.mcap')}")
    add_engine_option(p, "the processed recording's engine")
    from .model_defaults import MAX_BAND_PCT

    p.add_argument("--max-band-pct", type=POSITIVE_FLOAT, default=MAX_BAND_PCT, metavar="PCT",
                   help="warn when a cycle's 2-sigma band of Pmax (its error bar) is wider than PCT %% of Pmax, "
                        f"and count those cycles (default {MAX_BAND_PCT:g})")
    from .viewer import add_viewer_argument

    add_viewer_argument(p)


def add_model_option(parser: argparse.ArgumentParser, help: str, *, required: bool) -> None:
    """``--model FILE``: the model a command uses (``view``, ``evaluate``, ``predict``), given
    the same way everywhere; the recordings are the positional arguments (:func:`add_recordings`)."""
    add_input(parser, "--model", expects="a model .json", names=model_files, required=required, metavar="MODEL",
              help=help)


class _Recordings(_ExpandGlobs):
    """The recordings of a command that takes ``--model``: a first one that is a model JSON
    (the model given as a positional argument) is refused, saying to give it as ``--model``."""

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace, values: Any,
                 option_string: str | None = None) -> None:
        first = values[0] if isinstance(values, list) and values else values
        if isinstance(first, str) and first.lower().endswith(".json"):
            command = parser.prog.split()[-1]
            raise argparse.ArgumentError(self, f"{first} is a model: give it as --model {first} "
                                               f"(crankpress {command} --model MODEL RECORDING ...)")
        super().__call__(parser, namespace, values, option_string)


def add_recordings(parser: argparse.ArgumentParser, help: str, *, nargs: str = "+") -> None:
    """The positional recordings of a command that takes ``--model`` (:func:`add_model_option`):
    one (``nargs=None``) or more, quoted glob patterns expanded."""
    expects = "a processed .mcap recording" if nargs == "+" else "a .mcap recording"
    action = parser.add_argument("files" if nargs == "+" else "file", nargs=nargs, action=_Recordings,
                                 metavar="RECORDING" if nargs == "+" else "FILE", help=help)
    action.expects = expects  # type: ignore[attr-defined]  # read back by input_arguments (getattr)


def model_files(path: Path) -> list[Path]:
    """The files the model ``path`` (its JSON) is read with: the bundle's other files that exist
    (weights, baselines, curves: :func:`~crankpress.model.io.bundle_paths`) and the weights each
    JSON names (``weights_file``). Best effort: a file that cannot be read adds nothing (reading
    the model reports it)."""
    import json

    from ..model.io import bundle_paths

    files = [p for p in bundle_paths(path) if p.exists() and p != path]
    for doc in [path, *(p for p in files if p.suffix == ".json")]:
        try:
            name = json.loads(doc.read_text(encoding="utf-8")).get("weights_file")
        except (OSError, ValueError, AttributeError):
            continue
        if isinstance(name, str) and name and Path(name).name == name and doc.with_name(name) not in files:
            files.append(doc.with_name(name))
    return files


def predict_outputs(files: Sequence[Path], output: Path | None) -> list[Path]:
    """Output path of every input: ``output`` itself for one recording (unless it is a folder),
    else ``output / (stem + PREDICTED_TAG + ".mcap")``; without ``output`` that name beside each
    input (:func:`~crankpress.recording.output.default_output`); two outputs of one name are refused."""
    from ..recording.output import OutputKind, default_output

    files = list(files)
    if output is None:
        outs = [default_output(f, OutputKind.RECORDING, PREDICTED_TAG) for f in files]
        if len(set(outs)) != len(outs):
            raise ValueError(f"{', '.join(map(str, files))}: two recordings would be predicted into one file; "
                             "give -o FOLDER")
        return outs
    if len(files) == 1 and not output.is_dir():
        return [output]
    if output.exists() and not output.is_dir():
        raise ValueError(f"-o {output}: a file; with {len(files)} recordings -o must be a folder; give a folder name")
    outs = [output / default_output(f, OutputKind.RECORDING, PREDICTED_TAG).name for f in files]
    if len(set(outs)) != len(outs):
        raise ValueError(f"-o {output}: two recordings share a file name ({', '.join(map(str, files))}); predict "
                         "them into different folders")
    return outs


def _flagged_warning(f: Path) -> Callable[[str], None]:
    """``warn(reason)`` of :func:`crankpress.model.predict.write_predictions` for recording ``f``."""
    from ..model.multi import UNTRAINED_WARNING
    from ..model.predict import IMPLAUSIBLE_KIND, UNMAPPED_WARNING, WIDE_BAND_WARNING

    def warn(r: str) -> None:
        tail = "" if IMPLAUSIBLE_KIND in r or r.startswith((WIDE_BAND_WARNING, UNMAPPED_WARNING)) \
            or UNTRAINED_WARNING in r else \
            "; those cycles are flagged (outside_validity markers on /events)"
        from ..wording import fit

        print(fit(f"warning: {f.name}: {r}{tail}"), file=sys.stderr)

    return warn


def run_predict(args: argparse.Namespace) -> int:
    from ..progress import bar, files_phrase, starting

    outs = predict_outputs(args.files, args.output)
    from ..recording.output import OutputKind, check_output, declare_output
    from .viewer import check_viewer_save

    for out in outs:  # every output checked before the first is written
        check_output(out, overwrite=args.overwrite, what=OutputKind.RECORDING)
        declare_output(out, "output")
    check_viewer_save(args)
    into = args.output if args.output is not None else (outs[0] if len(outs) == 1 else "files beside the inputs")
    starting(f"predicting {files_phrase(args.files)} with {args.model} into {into}")
    from ..model.predict import write_predictions
    from ..process.dataset import load_cycles
    from .viewer import open_job_viewer

    if args.output is not None and (len(outs) > 1 or outs[0].parent != args.output.parent):
        args.output.mkdir(parents=True, exist_ok=True)
    from ..model.estimator import label_of
    from ..model.workflow import load_bundle

    bundle = load_bundle(args.model)
    method = bundle.method(args.method, what=f"the model {args.model}")  # refused before anything is written
    note_unchecked(bundle, args.model)
    from ..wording import fit, plural

    shown = bar(len(outs), "predicting", "recordings", quiet=args.quiet)
    for f, out in zip(args.files, outs, strict=True):
        meta = load_cycles(f).metadata
        desc, note = resolve_for(meta, engine_override(args, meta))
        done = write_predictions(args.model, f, out, overwrite=args.overwrite, engine=(desc, note),
                                 warn=_flagged_warning(f), max_band_pct=args.max_band_pct, method=args.method)
        flagged = [f"{k} {what}" for k, what in ((done.outside_validity, "outside the model's validity range"),
                                                 (done.implausible, "implausible, written as NaN"),
                                                 (done.wide_band, f"with a 2-sigma band of Pmax wider than "
                                                                  f"{args.max_band_pct:g} %"),
                                                 (done.unmapped, "between the trained points, their band without "
                                                                 "the error there")) if k]
        if done.untrained_cylinders:
            flagged.append(f"cylinders {', '.join(map(str, done.untrained_cylinders))} not trained, without a band"
                           if len(done.untrained_cylinders) > 1 else
                           f"cylinder {done.untrained_cylinders[0]} not trained, without a band")
        flagged += [f"{plural(k, 'cylinder-cycle')} {what}" for k, what in (
            (done.misfires, "rated a misfire by the crank kinematics (flagged MISFIRE)"),
            (done.flagged_inputs, "whose measured figures are flagged (their CycleFlag carried)")) if k]
        shown.update(1)
        shown.write(f"wrote {out}", file=sys.stdout)
        shown.write(fit(f"  reconstructed pressure of {plural(done.cycles, 'cycle')}"
                        + (f" ({'; '.join(flagged)})" if flagged else "") + f", by {label_of(method)}"),
                    file=sys.stdout)
    shown.close()
    viewer = open_job_viewer(args, outs[0].name, model=True)
    if viewer is not None:
        from ..model.predict import reconstruction_arrays
        from ..viz.log_model import log_reconstruction

        viewer.call(log_reconstruction, **reconstruction_arrays(bundle, load_cycles(args.files[0]), method))
        viewer.close()
    return 0


def add_study(sub: argparse._SubParsersAction) -> None:
    from .study_settings import StudySettings

    s = StudySettings
    p = add_command(
        sub, "study", run_study_cmd,
        help="reproduce the paper's study on the simulated test bed and write docs/results.md",
        description=(
            "Record (reusing recordings already in the work folder, never overwriting them), calibrate, "
            "process, train and score the paper's study: synthesised acceleration with 8 and 24 hidden "
            "neurons, processed acceleration, velocity, velocity + acceleration, each trained at 1000 rpm "
            "10 Nm and tested at 1000/10 (unseen cycles), 1000/20 and 1500/10; a multi-condition model "
            "trained on a grid of speeds and loads and tested between them, on the built-in engine, on "
            "a second simulated engine (other geometry, inertia, encoder pattern, index 17 deg after TDC, "
            "its offset measured from motored cycles as `crankpress tdc` does), on one with its driveline "
            "mode between the trained speeds and on one with a dual-mass flywheel; the seed-to-seed spread of "
            "the key rows. Every row shows RAGD beside teacher forcing, the physical inverse, the "
            "average cycle and the inverse model. Writes a markdown report (and its raw numbers as JSON "
            "beside it) with an acceptance row per target, met or not."
        ),
        epilog=(
            "examples:\n"
            "  crankpress study                      # the full study, four engines, ~12 min on 2 idle cores\n"
            "  crankpress study --engines default,b  # the two linear engines only, ~8 min\n"
            "  crankpress study --quick -o /tmp/r.md --work-dir /tmp/study   # smoke test, seconds"
        ),
    )
    # --epochs, --cycles, --train-cycles, --seeds default to None ("not given"), so that --quick can
    # supply its own values; without --quick the StudySettings defaults named in the help apply.
    add_output(p, "report, its raw numbers beside it as .json (default %(default)s; the recordings of "
                  "--work-dir are reused, never overwritten)", default=Path(s.output))
    add_overwrite(p)
    p.add_argument("--work-dir", type=Path, default=Path(s.work_dir),
                   help="folder of the recordings (default %(default)s; existing files are reused)")
    p.add_argument("--epochs", type=POSITIVE_INT, default=None,
                   help=f"epochs of every training run (default {s.epochs})")
    p.add_argument("--cycles", type=POSITIVE_INT, default=None,
                   help=f"cycles per recorded test point (default {s.cycles})")
    p.add_argument("--train-cycles", type=POSITIVE_INT, default=None,
                   help=f"single-point training cycles, presented in rotating blocks of {s.block_cycles} "
                        f"(default {s.train_cycles})")
    p.add_argument("--seeds", type=_seeds, default=None,
                   help=f"seeds of the spread of the key rows, comma list (default {','.join(map(str, s.seeds))})")
    p.add_argument("--engines", type=lambda t: tuple(x.strip() for x in t.split(",") if x.strip()), default=None,
                   help="simulated engines of the multi-condition model, comma list of names in "
                        f"core/cli/study.py SIM_ENGINES (default {','.join(s.engines)})")
    p.add_argument("--jobs", type=POSITIVE_INT, default=s.jobs,
                   help="worker processes, each single-threaded (default %(default)s)")
    p.add_argument("--quick", action="store_true", help="tiny settings (smoke test; numbers meaningless)")
    add_quiet(p, "no progress bars")


def run_study_cmd(args: argparse.Namespace) -> int:
    from ..progress import starting

    starting(f"study: recording, training and scoring into {args.output}")
    from .study import StudySettings, run_study

    kw: dict[str, Any] = {"output": str(args.output), "work_dir": str(args.work_dir), "jobs": args.jobs}
    for name in ("epochs", "cycles", "train_cycles", "seeds", "engines"):
        if getattr(args, name) is not None:
            kw[name] = getattr(args, name)
    from .study import SIM_ENGINES, sim_config

    unknown = [e for e in kw.get("engines", ()) if e not in SIM_ENGINES]
    if unknown or kw.get("engines") == ():
        raise ValueError(f"--engines: {', '.join(unknown) or 'empty'} is not a study engine; known: "
                       f"{', '.join(SIM_ENGINES)}")
    for e in kw.get("engines", ()):
        try:
            sim_config(e)
        except ValueError as exc:
            raise ValueError(f"--engines: {exc}") from None
    from ..recording.output import OutputKind, check_output

    for path in (args.output, args.output.with_suffix(".json")):  # refused now, not after the hours of work
        check_output(path, overwrite=args.overwrite, what=OutputKind.REPORT)
    s = StudySettings.quick_settings(**kw) if args.quick else StudySettings(**kw)
    run_study(s, progress=not args.quiet, overwrite=args.overwrite)
    return 0


COMMANDS = (add_train, add_evaluate, add_predict, add_model_info, add_study)

if __name__ == "__main__":  # pragma: no cover
    sys.exit("use the crankpress command")
