"""A campaign on Dask distributed: every raw recording of a batch processed as ``crankpress process`` does.

:func:`run_batch` submits one task per recording (:func:`process_task`; the worker gets the file's
path, never its bytes) to a Dask cluster: a :class:`~distributed.LocalCluster` on this machine
(``scheduler="local"`` or ``"local:N"``) or an existing scheduler (``"tcp://HOST:PORT"``). A task
processes its recording with :func:`~crankpress.process.offline.process_file` (its own
:class:`~crankpress.recording.info.RecordingInfo`, the chain configured by
:meth:`~crankpress.process.pipeline.PipelineConfig.for_recording`), optionally predicts with a model,
writes the recording's partition of the campaign table
(:func:`~crankpress.process.cycle_table.write_partition`) and, last, its manifest. The layout of ``out``::

    out/derived/<path relative to the inputs' folder>/<stem>_processed.mcap   (and <stem>_pred.mcap)
    out/cycles/recording=<key>/part-0.parquet                                  the campaign table
    out/failures.parquet                                                       this run's failures
    out/.crankpress-batch/<key>.json                                           one manifest a recording

A recording is skipped when its manifest (:func:`manifest_of`) records that it was made from what
it would be processed with now and its outputs exist (:func:`up_to_date`); a task that does not
finish leaves no manifest, so a rerun of a killed batch redoes exactly the unfinished recordings.
A recording that fails (a corrupt, truncated or foreign file, no usable cycle, a worker that died
on it) is reported with its reason and every other one is processed.
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib.util
import json
import os
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any

from distributed import WorkerPlugin

from ..recording.output import PREDICTED_TAG, PROCESSED_TAG

__all__ = ["run_batch", "BatchSummary", "BatchJob", "TaskResult", "process_task", "manifest_of", "made_from",
           "up_to_date", "code_version", "format_batch_summary", "inputs_root", "parse_scheduler", "MANIFEST_DIR",
           "DERIVED_DIR",
           "BatchError", "WORKER_MEMORY_LIMIT_BYTES", "CONNECT_TIMEOUT_S",
           "ALLOWED_FAILURES", "check_shared_inputs", "check_writable", "campaign_root", "CAMPAIGN_FILE"]

#: The manifests' folder under ``out`` (one JSON file a recording, written last).
MANIFEST_DIR = ".crankpress-batch"
#: The derived recordings' folder under ``out`` (the inputs' folders below it).
DERIVED_DIR = "derived"
#: The file under ``out`` that holds the campaign's folder, the common folder of its first batch's inputs:
#: every later batch into ``out`` names its recordings relative to it (:func:`campaign_root`).
CAMPAIGN_FILE = ".crankpress-campaign.json"
#: Memory a worker of a LocalCluster may use at most, bytes (or its share of the machine's memory
#: when that is less): a task streams its recording through the chain in ~4 s runs and holds one
#: recording's per-cycle figures (and, with a model, its cycles' angle-domain arrays): tens of MB.
WORKER_MEMORY_LIMIT_BYTES = 2 << 30
#: How long to wait for a scheduler to answer and for its first worker, s.
CONNECT_TIMEOUT_S = 10.0
#: How often a task may be on a worker that dies before the recording fails
#: (``distributed.scheduler.allowed-failures`` of a LocalCluster's scheduler): 0, a recording that
#: kills its worker fails at once and is not handed to the next one.
ALLOWED_FAILURES = 0
#: The manifest's layout version (a manifest of another layout is not trusted: the recording is redone).
MANIFEST_VERSION = 1


class BatchError(ValueError):
    """A recording of a batch gave no usable result, or its output is a file this batch did not write."""


@dataclass(frozen=True)
class BatchJob:
    """What one task processes: a recording, where its outputs go, and what it is processed with."""

    src: Path  # absolute
    key: str  # the recording's partition name (recording_key)
    out: Path  # the batch's output folder, absolute
    derived: Path  # absolute
    predicted: Path | None
    encoder: Path | None = None
    tooth_calibration: Path | None = None
    engine: Path | None = None
    engine_override: bool = False
    adc_clock_ppm: float = 0.0  # the ADC's clock against the counters' (``process --adc-clock-ppm``)
    model: Path | None = None
    predict: Callable[..., Any] | None = None  # write_predictions(model, derived, out, overwrite=, warn=)
    inputs_sha256: tuple = ()  # (name, sha256 or None) of the calibration, engine and model files
    code: str | None = None  # the code version recorded (None: code_version() of the worker that runs it)
    force: bool = False


@dataclass
class TaskResult:
    """What a task reports back."""

    key: str
    src: Path
    status: str  # "processed", "skipped" (up to date) or "left_out" (a crankpress output, not a raw recording)
    task_s: float = 0.0  # time in the worker, s
    rows: int = 0  # rows of its partition
    notes: list = field(default_factory=list)  # warnings of its processing
    peak_rss_mb: float = 0.0  # the worker process's peak resident memory so far, MB
    source_sha256: str = ""  # of the recording (processed or skipped; "" when left out)
    stored_warnings: int = 0  # warnings of the whole run stored in its derived file (processed or skipped)


@dataclass
class BatchSummary:
    """What a batch did: the recordings processed, skipped (up to date) and failed (with why)."""

    processed: list = field(default_factory=list)  # Path of every recording processed
    skipped: list = field(default_factory=list)  # Path of every recording whose outputs were up to date
    left_out: list = field(default_factory=list)  # (Path, reason) of every input that is a crankpress output
    failed: list = field(default_factory=list)  # (Path, reason) of every recording that failed
    wall_s: float = 0.0  # the batch's wall time, s (the call to the last result)
    startup_s: float = 0.0  # of it, until the cluster was ready and every worker warmed, s
    task_s: dict = field(default_factory=dict)  # Path -> processing time in the worker, s (processed ones)
    workers: int = 0
    scheduler: str = ""
    notes: dict = field(default_factory=dict)  # warning line -> how many recordings had it
    noted: dict = field(default_factory=dict)  # warning line -> the keys (table's `recording`) of those that had it
    peak_rss_mb: float = 0.0  # the largest peak resident memory a worker reported, MB
    rows: int = 0  # rows written into the campaign table this run
    same_file: list = field(default_factory=list)  # tuples of the inputs (2 or more) that are one file's bytes
    #: (derived Path, how many, skipped) of every recording whose derived file stores warnings of its run
    stored_warnings: list = field(default_factory=list)

    @property
    def ok(self) -> bool:
        """Whether no recording failed."""
        return not self.failed


# ---- the rule of "up to date" ----
@lru_cache(maxsize=1)
def code_version() -> str:
    """``crankpress.__version__`` and the SHA-256 of crankpress's Python sources (every ``.py`` file of
    the package and its stage packages, by path and content): a processed recording is redone when
    either changed; the version alone would miss changes that are not released yet."""
    from .. import __version__

    h = hashlib.sha256()
    for package in ("crankpress", "crankpress.acquire", "crankpress.process", "crankpress.model", "crankpress.viz"):
        spec = importlib.util.find_spec(package)
        for folder in (spec.submodule_search_locations or []) if spec is not None else []:
            root = Path(folder)
            for path in sorted(root.rglob("*.py")):
                h.update(f"{package}/{path.relative_to(root).as_posix()}\0".encode())
                h.update(path.read_bytes())
    return f"{__version__}+src.{h.hexdigest()[:16]}"


def files_sha256(paths: Sequence[Path]) -> str:
    """One SHA-256 over several files (their names and contents, in the order given)."""
    from .derived import sha256_of

    h = hashlib.sha256()
    for p in paths:
        h.update(f"{p.name}\0{sha256_of(p)}\0".encode())
    return h.hexdigest()


def made_from(job: BatchJob, source_sha256: str) -> dict:
    """What ``job``'s outputs are made from, as its manifest records it: the source's and every input
    file's SHA-256 (None: not given), ``engine_override``, the ADC clock when one is given, the code
    version (:func:`code_version`) and where the outputs go (relative to ``out``)."""
    rel = {"derived": job.derived.relative_to(job.out).as_posix(),
           "predicted": job.predicted.relative_to(job.out).as_posix() if job.predicted is not None else None}
    return {"source_sha256": source_sha256, **dict(job.inputs_sha256), "engine_override": job.engine_override,
            **({"adc_clock_ppm": job.adc_clock_ppm} if job.adc_clock_ppm else {}),
            "code": job.code if job.code is not None else code_version(), "layout": rel}


def manifest_of(job: BatchJob, source_sha256: str, outputs: Sequence[Path]) -> dict:
    """The manifest of ``job``: :func:`made_from` and the ``outputs`` written (relative to ``out``).
    A recording is up to date when its stored manifest was made from the same and every output
    it lists exists (:func:`up_to_date`)."""
    return {"manifest": MANIFEST_VERSION, "source": job.src.name, "made_from": made_from(job, source_sha256),
            "outputs": [p.relative_to(job.out).as_posix() for p in outputs]}


def up_to_date(job: BatchJob, source_sha256: str, manifest: dict | None) -> bool:
    """Whether ``manifest`` (the stored one, or None) says ``job``'s outputs are current: the same
    layout version, made from the same (:func:`made_from`), and every output it lists exists."""
    if manifest is None or manifest.get("manifest") != MANIFEST_VERSION:
        return False
    if manifest.get("made_from") != made_from(job, source_sha256):
        return False
    outputs = manifest.get("outputs")
    return isinstance(outputs, list) and all(isinstance(p, str) and (job.out / p).is_file() for p in outputs)


def manifest_path(out: Path, key: str) -> Path:
    """``out/.crankpress-batch/<key>.json``."""
    return out / MANIFEST_DIR / f"{key}.json"


def _read_manifest(path: Path) -> dict | None:
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return doc if isinstance(doc, dict) else None


def _write_json_atomic(path: Path, doc: dict) -> None:
    from ..recording.output import temp_name

    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(temp_name(path.name, os.urandom(4).hex(), hidden=True))
    try:
        tmp.write_text(json.dumps(doc, indent=1, sort_keys=True) + "\n")
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def _is_ours(path: Path, source_sha256: str, previous: dict | None, out: Path) -> bool:
    """Whether an existing output ``path`` may be replaced: a manifest of this batch names it, or it is
    a recording crankpress derived from this very source (its provenance's ``source_sha256``)."""
    if previous is not None and path.relative_to(out).as_posix() in (previous.get("outputs") or []):
        return True
    from ..recording.reader import open_recording

    try:
        prov = open_recording(path).metadata.get("provenance") or {}
    except Exception:  # not a recording at all: a user's file
        return False
    return prov.get("source_sha256") == source_sha256


def _peak_rss_mb() -> float:
    try:
        import resource
    except ImportError:  # not on this platform
        return 0.0
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # kB on Linux


def process_task(job: BatchJob) -> TaskResult:
    """Process one recording of a batch on a worker (skipped when up to date, see :func:`manifest_of`).

    Order: the stale manifest removed, the derived recording, the prediction, the table partition,
    then the manifest (atomically, last), so that a task killed at any moment leaves no manifest.

    Raises
    ------
    BatchError
        No usable cycle (:func:`~crankpress.process.offline.refuse_unusable`), or an output exists
        that this batch did not write (never replaced).
    Exception
        Whatever reading or processing the file raised (a corrupt, truncated or foreign file).
    """
    from ..recording.info import read_info
    from .cycle_table import cycle_table, write_partition
    from .derived import sha256_of
    from .offline import figure_warnings, process_file, refuse_unusable, warning_lines

    start = time.perf_counter()
    made_by = read_info(job.src).output_of  # a file processed in place, matched by "**/*.mcap"
    if made_by is not None:
        return TaskResult(job.key, job.src, "left_out", time.perf_counter() - start,
                          notes=[f"{made_by}, not a raw recording"], peak_rss_mb=_peak_rss_mb())
    sha = sha256_of(job.src)
    mpath = manifest_path(job.out, job.key)
    previous = _read_manifest(mpath)
    if not job.force and up_to_date(job, sha, previous):
        return TaskResult(job.key, job.src, "skipped", time.perf_counter() - start, peak_rss_mb=_peak_rss_mb(),
                          source_sha256=sha, stored_warnings=len(read_info(job.derived).stored_warnings))
    for p in (job.derived, job.predicted):
        if p is not None and p.exists() and not _is_ours(p, sha, previous, job.out):
            raise BatchError(f"{p} exists and is not an output of crankpress batch for {job.src}; crankpress never "
                             "overwrites it: move it away, or choose another --out")
    mpath.unlink(missing_ok=True)
    _remove_partition(job.out, job.key)
    job.derived.parent.mkdir(parents=True, exist_ok=True)
    notes: list[str] = []
    summary = process_file(job.src, job.derived, encoder=job.encoder, tooth_calibration=job.tooth_calibration,
                           engine=job.engine, engine_override=job.engine_override, overwrite=True,
                           only_its_calibration=True, say=notes.append, warn=notes.append, source_sha256=sha,
                           overlap=False,  # one thread a task: the workers fill the cores (the same bytes)
                           adc_clock_ppm=job.adc_clock_ppm)
    refusal = refuse_unusable(summary, job.src)
    if refusal is not None:
        raise BatchError(refusal.removeprefix("error: "))
    stored = warning_lines(summary)  # as `process` prints them, and as the derived file stores them
    notes += [n for n in (summary.tdc_note, *(f"warning: {w}" for w in stored)) if n]
    notes += figure_warnings(summary)  # as `process` prints them: clipped cylinders, flags, a COV no spread
    outputs = [job.derived]
    if job.model is not None and job.predicted is not None and job.predict is not None:
        if summary.counts.get("CycleMetrics"):
            job.predict(job.model, job.derived, job.predicted, overwrite=True,
                        warn=lambda w: notes.append(f"warning: {w}"))
            outputs.append(job.predicted)
        else:
            notes.append("warning: no cycles (no pressure processed): nothing to predict")
    rows = 0
    if summary.counts.get("CycleMetrics"):  # a recording without pressure has kinematics only: no rows
        table = cycle_table(job.derived, recording=job.key, source_sha256=sha,
                            predicted=job.predicted if job.predicted in outputs else None)
        outputs.append(write_partition(table, job.out, job.key))
        rows = table.num_rows
    _write_json_atomic(mpath, manifest_of(job, sha, outputs))
    return TaskResult(job.key, job.src, "processed", time.perf_counter() - start, rows,
                      [n for n in notes if n.startswith("warning")], _peak_rss_mb(), sha, len(stored))


# ---- the cluster ----
def parse_scheduler(scheduler: str, workers: int | None = None) -> tuple[str | None, int | None]:
    """``(address, None)`` of ``"tcp://HOST:PORT"`` (an existing scheduler), or ``(None, n)`` of
    ``"local"`` / ``"local:N"`` (a LocalCluster of ``n`` workers; ``workers`` wins, else the usable cores).

    Raises
    ------
    ValueError
        Any other form (names the option and the accepted forms).
    """
    if scheduler.startswith(("tcp://", "tls://", "inproc://")):
        return scheduler, None
    name, _, count = scheduler.partition(":")
    if name == "local" and (not count or (count.isdigit() and int(count) >= 1)):
        n = workers if workers is not None else (int(count) if count else usable_cores())
        return None, n
    raise ValueError(f"--scheduler {scheduler}: not a scheduler; use local, local:N (N workers on this machine) or "
                     "tcp://HOST:PORT (a running `dask scheduler`)")


def usable_cores() -> int:
    """The cores this process may run on (its CPU affinity), at least 1."""
    return max(1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1))


def worker_memory_limit(n_workers: int) -> int:
    """Bytes a LocalCluster worker may use: :data:`WORKER_MEMORY_LIMIT_BYTES`, or its share of the
    machine's memory when that is less."""
    from distributed.system import MEMORY_LIMIT

    return int(min(WORKER_MEMORY_LIMIT_BYTES, MEMORY_LIMIT / max(n_workers, 1)))


class WarmKernels(WorkerPlugin):  # type: ignore[misc]  # distributed is not typed for mypy here
    """A worker plugin: on a worker's start, import the chain and run ``warm`` (numba's kernels
    loaded from its on-disk cache, or compiled once there), so that every task finds them ready."""

    name = "crankpress-warm"
    idempotent = True

    def __init__(self, warm: Callable[[], object] | None) -> None:
        self.warm = warm

    def setup(self, worker: Any) -> None:
        import crankpress.process.cycle_table  # noqa: F401
        import crankpress.process.offline  # noqa: F401

        if self.warm is not None:
            with contextlib.redirect_stdout(sys.stderr):
                self.warm()


@contextlib.contextmanager
def _client(address: str | None, n_workers: int | None, warm: Callable[[], object] | None) -> Any:
    """A distributed Client of ``address`` (waiting for a worker), or of a LocalCluster of ``n_workers``
    bound to 127.0.0.1 (no dashboard), with the kernels warmed on every worker."""
    import logging

    import dask
    from distributed import Client, LocalCluster

    plugin = WarmKernels(warm)
    with contextlib.ExitStack() as stack:
        if address is None:
            assert n_workers is not None
            stack.enter_context(dask.config.set({"distributed.scheduler.allowed-failures": ALLOWED_FAILURES}))
            cluster = stack.enter_context(LocalCluster(
                n_workers=n_workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                dashboard_address=None, scheduler_kwargs={"dashboard": False, "dashboard_address": "127.0.0.1:0"},
                silence_logs=logging.CRITICAL,
                memory_limit=worker_memory_limit(n_workers)))
            client = stack.enter_context(Client(cluster))
        else:
            try:
                client = stack.enter_context(Client(address, timeout=f"{CONNECT_TIMEOUT_S}s"))
            except (OSError, TimeoutError) as exc:
                raise ValueError(f"--scheduler {address}: no scheduler answered within {CONNECT_TIMEOUT_S:g} s "
                                 f"({type(exc).__name__}); start one (`dask scheduler --host HOST --port PORT`) or "
                                 "check the address") from None
            try:
                client.wait_for_workers(1, timeout=CONNECT_TIMEOUT_S)
            except TimeoutError:
                raise ValueError(f"--scheduler {address}: no worker connected within {CONNECT_TIMEOUT_S:g} s; start "
                                 f"one (`dask worker {address} --nthreads 1`) or check the address") from None
        client.register_plugin(plugin, name=WarmKernels.name)
        yield client


# ---- the batch ----
def inputs_root(inputs: Sequence[Path]) -> Path:
    """The common folder of a batch's inputs (absolute): the recordings' keys and outputs are relative to it."""
    folders = [str(Path(p).resolve().parent) for p in inputs]
    return Path(os.path.commonpath(folders))


def _reason(future: Any, path: Path, debug: bool) -> str:
    """One line on why a task failed: the exception's class and message (a worker that died said in
    words); with ``debug`` the worker's traceback after it."""
    from distributed import KilledWorker

    exc = future.exception()
    if isinstance(exc, KilledWorker):
        line = (f"the worker processing it died (killed, or out of memory: {WORKER_MEMORY_LIMIT_BYTES >> 20} MB "
                "a worker at most)")
    else:
        text = " ".join(str(exc).split())
        text = text.replace(f"{path}: ", "")  # the line names the file once, first
        line = f"{type(exc).__name__}: {text}" if text else type(exc).__name__
    if debug:
        import traceback

        line += "\n" + "".join(traceback.format_tb(future.traceback())).rstrip()
    return line


def run_batch(inputs: Sequence[Path], out: Path, *, encoder: Path | None = None, engine: Path | None = None,
              model: Path | None = None, scheduler: str = "local", workers: int | None = None, force: bool = False,
              progress: bool = True, tooth_calibration: Path | None = None, engine_override: bool = False,
              predict: Callable[..., Any] | None = None, warm: Callable[[], object] | None = None,
              model_files: Sequence[Path] = (), debug: bool = False,
              echo: Callable[[str], object] | None = None, adc_clock_ppm: float = 0.0) -> BatchSummary:
    """Process every raw recording of ``inputs`` on a Dask cluster into ``out`` (module doc: the layout).

    Parameters
    ----------
    inputs : sequence of Path
        Raw recordings (.mcap); their keys and outputs are relative to their common folder.
    out : Path
        The output folder (created).
    encoder, tooth_calibration, engine, engine_override, adc_clock_ppm
        As ``crankpress process``'s options, the same for every recording (each recording takes the
        calibration of its chain and leaves out the other; the ADC clock: a campaign recorded with one
        pair of DAQ devices).
    model : Path, optional
        A model (``crankpress train``): every processed recording is predicted too (``predict``) and
        its table gets the ``reconstructed_*`` columns.
    model_files : sequence of Path
        The model's further files (weights, baselines), whose contents count as the model's for
        "up to date" (the front door's ``crankpress.cli.model.model_files``).
    predict : callable, optional
        Writes a prediction, ``predict(model, derived, out, overwrite=True, warn=callable)``:
        :func:`crankpress.model.predict.write_predictions` (the front door passes it: processing does
        not import the model). Needed with ``model``.
    scheduler : str
        ``"local"`` (a LocalCluster, one single-threaded worker a usable core), ``"local:N"``, or the
        address of a running scheduler (``"tcp://HOST:PORT"``).
    workers : int, optional
        The LocalCluster's workers (overrides ``local:N``).
    force : bool
        Redo every recording, up to date or not.
    progress : bool
        A progress bar (by :func:`crankpress.progress.bar_shown`'s rule).
    warm : callable, optional
        Run once on every worker before its first task (:class:`WarmKernels`): e.g. a small recording
        processed, so that numba's kernels are loaded or compiled before the tasks are timed.
    debug : bool
        Each failure's reason followed by the worker's traceback.
    echo : callable, optional
        Gets a line when a recording fails, as it happens (e.g. ``tqdm.write``, above the bar).

    Raises
    ------
    ValueError
        No inputs, ``model`` without ``predict``, a bad ``scheduler``, a scheduler that does not answer,
        a damaged calibration or engine description (:func:`check_shared_inputs`).
    """
    from distributed import as_completed

    from ..progress import bar
    from .cycle_table import recording_key, write_failures

    if not inputs:
        raise ValueError("no recordings to process; give at least one")
    if model is not None and predict is None:
        raise ValueError(f"--model {model}: no predict function given; pass predict=write_predictions "
                         "(crankpress.model.predict)")
    start = time.perf_counter()
    address, n_workers = parse_scheduler(scheduler, workers)
    check_shared_inputs(encoder=encoder, tooth_calibration=tooth_calibration, engine=engine)
    from .adc import adc_clock_problem

    clock = adc_clock_problem(adc_clock_ppm)
    if clock is not None:
        raise BatchError(f"--adc-clock-ppm: {clock}")
    out = Path(out).resolve()
    srcs = [Path(p).resolve() for p in inputs]
    root = campaign_root(out, srcs)
    ins = {"encoder_sha256": encoder, "tooth_calibration_sha256": tooth_calibration, "engine_sha256": engine}
    inputs_sha256 = [(k, files_sha256([Path(p)]) if p is not None else None) for k, p in ins.items()]
    model_set = [Path(model), *model_files] if model is not None else []
    inputs_sha256.append(("model_sha256", files_sha256(model_set) if model is not None else None))
    jobs = []
    for src in srcs:
        rel = src.relative_to(root)
        derived = out / DERIVED_DIR / rel.with_name(f"{src.stem}{PROCESSED_TAG}.mcap")
        predicted = derived.with_name(f"{src.stem}{PREDICTED_TAG}.mcap") if model is not None else None
        jobs.append(BatchJob(src, recording_key(src, root), out, derived, predicted,
                             encoder=Path(encoder).resolve() if encoder else None,
                             tooth_calibration=Path(tooth_calibration).resolve() if tooth_calibration else None,
                             engine=Path(engine).resolve() if engine else None, engine_override=engine_override,
                             adc_clock_ppm=adc_clock_ppm,
                             model=Path(model).resolve() if model else None, predict=predict,
                             inputs_sha256=tuple(inputs_sha256), force=force))
    keys = [j.key for j in jobs]
    if len(set(keys)) != len(keys):
        twice = sorted({k for k in keys if keys.count(k) > 1})
        raise ValueError(f"two inputs have the key {twice[0]} (the same path but for the suffix); rename one")
    out.mkdir(parents=True, exist_ok=True)
    check_writable(out)  # before the cluster starts: not one failure a recording, then no summary
    if not (out / CAMPAIGN_FILE).exists():
        _write_json_atomic(out / CAMPAIGN_FILE, {"campaign": 1, "inputs_root": str(root)})
    summary = BatchSummary(scheduler=address or f"local:{n_workers}")
    with _client(address, n_workers, warm) as client:
        summary.startup_s = time.perf_counter() - start
        summary.workers = len(client.scheduler_info(n_workers=-1)["workers"])
        waiting = list(reversed(jobs))
        futures: dict[Any, BatchJob] = {}
        by_sha: dict[str, list[Path]] = {}
        running = as_completed()

        def submit() -> None:  # as many tasks in flight as the workers have threads, no more (see the docs)
            slots = max(1, sum(client.nthreads().values()))
            while waiting and running.count() < slots:
                job = waiting.pop()
                future = client.submit(process_task, job, key=f"crankpress-batch-{job.key}-{os.urandom(4).hex()}",
                                       pure=False, retries=0)
                futures[future] = job
                running.add(future)

        submit()
        shown = bar(len(jobs), "batch", "recordings", quiet=not progress)
        try:
            for future in running:
                job = futures.pop(future)
                if future.status == "finished":
                    res: TaskResult = future.result()
                    if res.status == "skipped":
                        summary.skipped.append(job.src)
                    elif res.status == "left_out":
                        summary.left_out.append((job.src, res.notes[0]))
                        _forget(job)
                        if echo is not None:
                            echo(f"left out: {job.src}: {res.notes[0]}")
                        res.notes = []
                    else:
                        summary.processed.append(job.src)
                        summary.task_s[job.src] = res.task_s
                        summary.rows += res.rows
                    if res.source_sha256:
                        by_sha.setdefault(res.source_sha256, []).append(job.src)
                    if res.stored_warnings:
                        summary.stored_warnings.append((job.derived, res.stored_warnings, res.status == "skipped"))
                    for n in res.notes:
                        summary.notes[n] = summary.notes.get(n, 0) + 1
                        summary.noted.setdefault(n, []).append(job.key)
                    summary.peak_rss_mb = max(summary.peak_rss_mb, res.peak_rss_mb)
                else:
                    reason = _reason(future, job.src, debug)
                    summary.failed.append((job.src, reason))
                    _forget(job)
                    if echo is not None:
                        echo(f"failed: {job.src}: {reason.splitlines()[0]}")
                minutes = (time.perf_counter() - start) / 60.0
                done = len(summary.processed) + len(summary.skipped)
                shown.set_postfix_str(f"done {len(summary.processed)}, skipped "
                                      f"{len(summary.skipped) + len(summary.left_out)}, failed "
                                      f"{len(summary.failed)}, {done / minutes:.1f}/min", refresh=False)
                shown.update(1)
                submit()
        finally:
            shown.close()
    order = {p: i for i, p in enumerate(srcs)}
    summary.failed.sort(key=lambda f: order[f[0]])
    summary.processed.sort(key=order.__getitem__)
    summary.skipped.sort(key=order.__getitem__)
    summary.left_out.sort(key=lambda f: order[f[0]])
    derived_of = {job.derived: job.src for job in jobs}
    summary.stored_warnings.sort(key=lambda w: order[derived_of[w[0]]])
    summary.same_file = sorted((tuple(sorted(paths, key=order.__getitem__)) for paths in by_sha.values()
                                if len(paths) > 1), key=lambda names: order[names[0]])
    write_failures([(str(p), r.splitlines()[0]) for p, r in summary.failed], out)
    summary.wall_s = time.perf_counter() - start
    return summary


def check_shared_inputs(*, encoder: Path | None = None, tooth_calibration: Path | None = None,
                        engine: Path | None = None) -> None:
    """Read the files every recording is processed with once, before a cluster starts: a damaged
    calibration or engine description is one error naming it, not a failure of every recording.

    Raises
    ------
    ValueError
        The file's own error (:class:`~crankpress.process.calibration.CalibrationError`,
        :class:`~crankpress.engine_description.EngineFileError` ...), naming it.
    """
    from ..engine_description import load_engine
    from .calibration import EncoderCalibration
    from .tooth_calibration import ToothCalibration

    if encoder is not None:
        EncoderCalibration.load(encoder)
    if tooth_calibration is not None:
        ToothCalibration.load(tooth_calibration)
    if engine is not None:
        load_engine(engine)


def campaign_root(out: Path, srcs: Sequence[Path]) -> Path:
    """The folder a batch into ``out`` names its recordings relative to (their table keys, derived files
    and manifests): the one ``out``'s :data:`CAMPAIGN_FILE` holds (the common folder of the first batch's
    inputs), else the common folder of ``srcs`` (absolute). A later batch of part of the campaign
    (``"runs/day1/*.mcap"`` after ``"runs/**/*.mcap"``) so finds its recordings up to date under the same
    keys, instead of processing them again under shorter ones beside the first rows.

    Raises
    ------
    BatchError
        An input lies outside the campaign's folder (its key would not be the campaign's), naming it.
    """
    doc = _read_manifest(out / CAMPAIGN_FILE)
    stored = doc.get("inputs_root") if doc is not None else None
    if not isinstance(stored, str):
        return inputs_root(srcs)
    root = Path(stored)
    outside = [p for p in srcs if not p.is_relative_to(root)]
    if outside:
        more = f" (and {len(outside) - 1} more)" if len(outside) > 1 else ""
        raise BatchError(f"--out {out}: holds the campaign of the recordings under {root} (its table, derived files "
                         f"and manifests are named by the paths below it, {out / CAMPAIGN_FILE}); {outside[0]}{more} "
                         f"lies outside it: give these recordings another --out, or move them under {root}")
    return root


def check_writable(out: Path) -> None:
    """Whether the batch can write into the folder ``out``: a file created there and removed again.

    Raises
    ------
    ValueError
        ``out`` is read-only (a read-only mount, no write permission, a full disk), naming ``--out``
        and the system's reason.
    """
    from ..recording.output import temp_name

    probe = out / temp_name("crankpress-batch-probe", os.urandom(4).hex(), hidden=True)
    try:
        probe.open("xb").close()
    except OSError as exc:
        raise BatchError(f"--out {out}: cannot write into this folder ({exc.strerror or exc}); crankpress batch "
                         "writes the derived recordings, the table and its manifests there: give a folder you "
                         "can write to") from None
    probe.unlink(missing_ok=True)


def _forget(job: BatchJob) -> None:
    """After ``job`` failed: its manifest and table partition removed (a stale partition would stay in
    the campaign table as if it were current; the recording is redone next time)."""
    manifest_path(job.out, job.key).unlink(missing_ok=True)
    _remove_partition(job.out, job.key)


def _remove_partition(out: Path, key: str) -> None:
    from .cycle_table import partition_path

    part = partition_path(out, key)
    part.unlink(missing_ok=True)
    with contextlib.suppress(OSError):
        part.parent.rmdir()


#: The recordings a warning of the summary names (their table keys) before "and N more": a warning of a few
#: recordings is one to look up, of many a pattern, whose first names are enough to start from.
NAMED_NOTES = 3


def format_batch_summary(s: BatchSummary, out: Path) -> str:
    """The readable end of a batch: counts, wall time, throughput, the time a recording took in a worker,
    the warnings (each once, with how many recordings had it), and every failure with its reason."""
    from ..wording import fit, plural, seconds

    total = len(s.processed) + len(s.skipped) + len(s.left_out) + len(s.failed)
    per_min = total / (s.wall_s / 60.0) if s.wall_s > 0 else float("inf")
    lines = [f"batch of {plural(total, 'recording')} on {plural(s.workers, 'worker')} ({s.scheduler}) into {out}",
             f"  processed {len(s.processed)}, skipped {len(s.skipped)} (up to date), "
             + (f"left out {len(s.left_out)} (crankpress outputs, not raw recordings), " if s.left_out else "")
             + f"failed {len(s.failed)}",
             f"  wall time {seconds(s.wall_s)} ({seconds(s.startup_s)} of it starting the workers), "
             f"{per_min:.1f} recordings/min"]
    if s.task_s:
        t = sorted(s.task_s.values())
        lines.append(f"  in the worker: {seconds(sum(t) / len(t))} a recording (median {seconds(t[len(t) // 2])}, "
                     f"longest {seconds(t[-1])}); {plural(s.rows, 'row')} into {out / 'cycles'}")
    if s.peak_rss_mb:
        lines.append(f"  peak memory of a worker {s.peak_rss_mb:.0f} MB")
    for note, n in sorted(s.notes.items(), key=lambda kv: -kv[1]):
        keys = sorted(s.noted.get(note, ()))
        which = "" if not keys or len(keys) == len(s.processed) else \
            " (" + ", ".join(keys[:NAMED_NOTES]) + (f" and {len(keys) - NAMED_NOTES} more" if len(keys) > NAMED_NOTES
                                                    else "") + ")"
        lines.append(f"  {n} of {plural(len(s.processed), 'recording')}{which}: {note}")
    if s.stored_warnings:
        lines.append("  warnings of a recording's run, stored in its derived file (`crankpress info FILE` shows "
                     "them):")
        lines.extend(f"    {path}: {plural(n, 'warning')}" + (" (up to date, not processed again)" if skipped else "")
                     for path, n, skipped in s.stored_warnings)
    for names in s.same_file:
        lines.append(f"  the same file (one SHA-256) under {len(names)} names, so the table holds its cycles "
                     f"{len(names)} times (the rows share source_sha256; keep one name): "
                     + ", ".join(str(p) for p in names))
    if s.left_out:
        lines.append("  left out (give the raw recordings they were made from, or patterns that do not match them):")
        lines.extend(f"    {p}: {r}" for p, r in s.left_out)
    if s.failed:
        lines.append(f"  failed ({out / 'failures.parquet'}):")
        lines.extend(f"    {p}: {r}" for p, r in s.failed)
    return "\n".join(fit(line) if "\n" not in line else line for line in lines)
