"""The paper's study on the simulated test bed, by one command: ``crankpress study``.

Records (into a work folder, reusing files already there and never overwriting them),
calibrates the encoder by a coast-down, processes every test point, trains and scores:

* single-point models trained at 1000 rpm 10 Nm with synthesised acceleration (8 and 24
  hidden neurons), processed acceleration, velocity, velocity + acceleration; each
  tested at 1000/10 (unseen cycles of the training recording), 1000/20 and 1500/10 (all
  cycles of recordings never seen in training);
* a multi-condition model (velocity + acceleration) trained on a grid of speeds and
  loads and tested at unseen points between them, for several weight seeds; its velocity
  input is scaled by the mean speed (per unit) instead of its standard deviation;
* the seed-to-seed spread (simulator seed and weight seed together) of the key rows;
* the multi-condition model again on a second simulated engine (:data:`SIM_ENGINES`
  ``"b"``: other geometry, inertia, encoder error pattern and index position), so that
  no figure rests on one engine.

Every row shows RAGD beside the baselines (teacher forced, physical inverse, average
cycle, inverse model). The result is a markdown report (default ``docs/results.md``).

Protocol of a single-point row: cycles ``0 .. train_cycles-1`` of the training recording
are the training set, presented as consecutive blocks of ``block_cycles`` cycles
("rotate": epoch ``e`` presents block ``e mod n_blocks``); the next ``val_cycles`` cycles
choose the best epoch (closed loop); the cycles from ``test_from`` on are the unseen test
cycles. Test cycles never influence training or selection.
"""

from __future__ import annotations

import json
import math
import os
import platform
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

from .model.estimator import EstimatorKind
from .model.evaluate import cycle_errors, summarise
from .model.workflow import METHODS, NO_PRIOR, TrainSettings, cycle_theta0_deg, evaluate, parse_prior, train_recordings

if TYPE_CHECKING:
    from .acquire.sim.config import SimConfig
    from .engine_description import EngineDescription
    from .model.workflow import Bundle, Split
    from .process.calibration import EncoderCalibration
    from .process.dataset import CycleSet

#: A study's results as run_study returns them and results JSON holds them (plain data).
Study = dict[str, Any]
#: (rpm, Nm, seed) of a recording of the study.
Point = tuple[float, float, int]

__all__ = ["StudySettings", "Job", "plan", "prepare_recordings", "run_job", "run_study", "write_report",
           "job_settings", "Lost", "Criterion"]

K = EstimatorKind
#: Keys of the methods in the study's results (plain data, as in the JSON beside the report).
LABELS = tuple(k.label for k in METHODS)
RAGD, TEACHER, PHYSICAL, AVERAGE, INVERSE, LAGGED = LABELS


@dataclass(frozen=True)
class StudySettings:
    """Everything that defines a study run (all of it is written into the report)."""

    work_dir: str = "recordings/study"
    output: str = "docs/results.md"
    cycles: int = 400                 # cycles per recorded test point
    epochs: int = 1000
    hidden: int = 24
    input_delay: int = 6
    output_delay: int = 6
    mu: float = 10.0
    alpha_rate: float = 0.9
    train_cycles: int = 100           # single-point training set (blocks of block_cycles, rotated)
    block_cycles: int = 10
    schedule: str = "rotate"
    val_cycles: int = 40
    test_from: int = 150              # first test cycle at the training point
    seeds: tuple = (0, 1, 2, 3, 4, 5)  # seed-to-seed spread of the key rows (simulator and weights)
    train_point: tuple[float, float] = (1000.0, 10.0)
    test_points: tuple = ((1000.0, 10.0), (1000.0, 20.0), (1500.0, 10.0))
    grid_points: tuple = ((1000.0, 10.0), (1000.0, 20.0), (2000.0, 10.0), (2000.0, 20.0))
    grid_test_points: tuple = ((1500.0, 15.0), (1500.0, 10.0))
    grid_train_per_point: int = 30    # cycles per grid point in the multi-condition training set
    grid_val_per_point: int = 10
    grid_seeds: tuple = (0, 1, 2)     # weight seeds of the multi-condition model (recordings: simulator seed 0)
    grid_velocity_scale: str = "mean"  # "mean": (omega - mean) / mean (per unit); "std": unit std like the others
    grid_prior: str = "lagged"        # what the multi-condition RAGD learns on (model.workflow.parse_prior)
    engines: tuple = ("default", "b")  # simulated engines of the multi-condition model (SIM_ENGINES keys)
    jobs: int = 2                     # worker processes (each single-threaded)
    quick: bool = False

    @classmethod
    def quick_settings(cls, **kw: Any) -> StudySettings:
        """Tiny settings for a smoke test (seconds, numbers meaningless)."""
        base: dict[str, Any] = dict(cycles=40, epochs=3, train_cycles=10, block_cycles=5, val_cycles=5, test_from=15,
                    grid_train_per_point=5, grid_val_per_point=3, grid_seeds=(0, 1), hidden=4, quick=True)
        base.update(kw)
        return cls(**base)


# ---------------------------------------------------------------- engines
#: Simulated engines of the study: name -> SimConfig sections that differ from the built-in
#: test bed (``SimConfig().replace(**sections)``). "b" is a 999 cc three-cylinder with a
#: longer stroke, a lighter flywheel, a lighter reciprocating mass, a stiffer-softer
#: driveline mode, an encoder with a larger and differently shaped error pattern, its index
#: 17 deg after cylinder 1's firing TDC, and slightly earlier, shorter combustion.
SIM_ENGINES = {
    "default": {},
    "b": {
        "engine": {"bore_m": 0.0719, "stroke_m": 0.082, "conrod_m": 0.1375, "compression_ratio": 10.5},
        "crank_train": {"j0_kg_m2": 0.085, "reciprocating_mass_kg": 0.33},
        "coupling": {"mode_hz": 12.0, "damping_ratio": 0.09},
        "encoder": {"seed": 1103, "error_rms_deg": 0.045, "harmonic_fraction": 0.8, "n_harmonics": 3,
                    "index_angle_deg": 17.0},
        "combustion": {"soc_mean_deg": -23.0, "duration_mean_deg": 50.0},
    },
}


def sim_config(engine: str) -> SimConfig:
    """The SimConfig of a study engine (:data:`SIM_ENGINES`)."""
    from .acquire.sim.config import SimConfig

    if engine not in SIM_ENGINES:
        raise ValueError(f"unknown study engine {engine!r}; known: {', '.join(SIM_ENGINES)}")
    return SimConfig().replace(**SIM_ENGINES[engine])


def engine_label(engine: str) -> str:
    """How the report names an engine: its name, bore x stroke and displacement."""
    g = sim_config(engine).engine.geometry()
    cc = g.displacement_m3 * 1e6
    return (f"engine {engine} ({g.n_cylinders} cyl, {g.bore_m * 1e3:.1f} x {g.stroke_m * 1e3:.1f} mm, "
            f"{cc:.0f} cc)")


# ---------------------------------------------------------------- recordings
def _tp_stem(rpm: float, nm: float, seed: int, cycles: int) -> str:
    return f"tp_{rpm:g}rpm_{nm:g}Nm_seed{seed}_{cycles}c"


def _write_new(path: Path, writer: Callable[..., object]) -> None:
    """Write ``path`` with ``writer(path)``; every crankpress writer is atomic
    (:mod:`crankpress.recording.output`), so a crash never leaves a half file to reuse."""
    writer(path)


def recording_points(s: StudySettings, engine: str = "default") -> list[Point]:
    """(rpm, Nm, seed) of every recording the study needs of an engine (the other engines
    have only the multi-condition model's grid and test points)."""
    pts: list[tuple[Any, ...]]
    if engine == "default":
        pts = [(*s.train_point, seed) for seed in s.seeds]
        pts += [(*p, 0) for p in (*s.test_points, *s.grid_points, *s.grid_test_points)]
    else:
        pts = [(*p, GRID_DATA_SEED) for p in (*s.grid_points, *s.grid_test_points)]
    out: list[Point] = []
    for p in pts:
        if p not in out:
            out.append(p)
    return out


def pipeline_fingerprint(calibration_file: str | Path, engine_file: str | Path | None = None) -> str:
    """Short hash of the processing code (``crankpress.process`` sources), the calibration
    and the engine description used (if any).

    Part of the processed file names, so a changed pipeline gets fresh processed files
    instead of silently reusing ones made by older code (nothing is overwritten).
    """
    import hashlib

    from . import process

    h = hashlib.sha256()
    for f in sorted(Path(process.__file__).parent.glob("*.py")):
        h.update(f.name.encode())
        h.update(f.read_bytes())
    h.update(Path(calibration_file).read_bytes())
    if engine_file is not None:
        h.update(Path(engine_file).read_bytes())
    return h.hexdigest()[:8]


#: Motored run of an engine whose index is not at TDC (the TDC offset comes from it).
MOTORED_RPM, MOTORED_CYCLES = 1000.0, 40


def index_guess_deg(engine: str) -> float:
    """What a test-bed engineer knows of the index position before measuring it: the
    simulator's true index-to-TDC angle rounded to 5 deg (the windows of the TDC search
    are centred there; the offset itself is measured)."""
    return 5.0 * round(sim_config(engine).encoder.index_angle_deg / 5.0)


def engine_description(work: Path, engine: str, calibration: EncoderCalibration) -> EngineDescription | None:
    """The engine description a user would write for a study engine, the TDC offset measured.

    An engine whose index lies at its TDC needs none (None: the recordings' own metadata
    are right). For the others, as on a test bed: record motored cycles, find the offset by
    :func:`crankpress.process.tdc.find_tdc_offset` (``crankpress tdc``), write it with the
    recording's geometry into ``work/engine.toml`` (kept and reused, never overwritten).
    """
    import dataclasses

    from .acquire.capture import record
    from .acquire.sim.testbed import SimTestBed
    from .engine_description import EngineDescription, load_engine
    from .process.tdc import find_tdc_offset
    from .recording.output import atomic_output
    from .recording.reader import open_recording

    cfg = sim_config(engine)
    if cfg.encoder.index_angle_deg == 0.0:
        return None
    path = work / "engine.toml"
    if not path.exists():
        motored = work / f"motored_{MOTORED_RPM:g}rpm_{MOTORED_CYCLES}c.mcap"
        if not motored.exists():
            _write_new(motored, lambda p: record(SimTestBed(cfg, mode="motored", speed_rpm=MOTORED_RPM,
                                                           cycles=MOTORED_CYCLES), p, progress=False))
        res = find_tdc_offset(motored, calibration=calibration, expected_offset_deg=index_guess_deg(engine))
        desc = EngineDescription.from_metadata(open_recording(motored).metadata["engine"], origin=str(path))
        desc = dataclasses.replace(desc, tdc_offset_deg=round(float(res.offset_deg), 3), name=f"study engine {engine}")
        with atomic_output(path, what="an engine description") as tmp:
            tmp.write_text(desc.to_toml())
    return load_engine(path)


def engine_work_dir(s: StudySettings, engine: str) -> Path:
    """The work folder of an engine's recordings (a subfolder for every engine but the default)."""
    return Path(s.work_dir) if engine == "default" else Path(s.work_dir) / f"engine_{engine}"


def prepare_recordings(s: StudySettings, progress: Callable[[str], object] | None = None,
                       engine: str = "default") -> dict[Point, str]:
    """Record, calibrate and process what is missing; returns {(rpm, Nm, seed): processed path}.

    Existing files in the work folder are reused as they are, never overwritten. Every
    engine has its own coast-down and encoder calibration.
    """
    from .acquire.capture import record
    from .acquire.sim.testbed import SimTestBed
    from .process.calibration import EncoderCalibration, calibrate_recording
    from .process.offline import process_recording

    work = engine_work_dir(s, engine)
    work.mkdir(parents=True, exist_ok=True)
    cfg = sim_config(engine)
    coast, enc = work / "coast_down.mcap", work / "encoder.json"
    if not coast.exists():
        _write_new(coast, lambda p: record(SimTestBed(cfg, mode="coast_down"), p, progress=False))
    if not enc.exists():
        _write_new(enc, lambda p: calibrate_recording(coast).save(p))
    cal = EncoderCalibration.load(enc)
    desc = engine_description(work, engine, cal)
    fp = pipeline_fingerprint(enc, None if desc is None else work / "engine.toml")
    out: dict[Point, str] = {}
    for rpm, nm, seed in recording_points(s, engine):
        stem = _tp_stem(rpm, nm, seed, s.cycles)
        raw, proc = work / f"{stem}.mcap", work / f"{stem}_processed_{fp}.mcap"
        if not raw.exists():
            _write_new(raw, lambda p, rpm=rpm, nm=nm, seed=seed: record(
                SimTestBed(cfg, speed_rpm=rpm, load_nm=nm, cycles=s.cycles, seed=seed), p, progress=False))
        if not proc.exists():
            _write_new(proc, lambda p, raw=raw: process_recording(raw, p, calibration=cal, progress=False,
                                                                  engine=desc))
        out[(rpm, nm, seed)] = str(proc)
        if progress:
            progress(f"{'' if engine == 'default' else f'engine {engine} '}{rpm:g} rpm {nm:g} Nm seed {seed}")
    return out


# ---------------------------------------------------------------- jobs
#: Single-point rows: key -> (label, inputs, hidden neurons or None for the study's default).
ROWS = {
    "synth8": ("synthesised acceleration, 8 hidden", ("alpha_synth",), 8),
    "synth24": ("synthesised acceleration, 24 hidden", ("alpha_synth",), None),
    "alpha": ("processed acceleration", ("alpha",), None),
    "omega": ("velocity", ("omega",), None),
    "va": ("velocity + acceleration", ("alpha", "omega"), None),
    "va_paper": ("velocity + acceleration, paper protocol (one block repeated)", ("alpha", "omega"), None),
}
#: Rows run with every seed (the seed-to-seed spread).
KEY_ROWS = ("va", "synth24", "va_paper")
#: Rows trained by the paper's protocol: the first block_cycles cycles presented every epoch.
PAPER_PROTOCOL = ("va_paper",)
MULTI = ("multi", "multi-condition, velocity + acceleration", ("alpha", "omega"))
#: Simulator seed of every recording of the multi-condition model (its jobs' seeds are weight seeds).
GRID_DATA_SEED = 0


@dataclass(frozen=True)
class Job:
    """One training run and the test points it is scored at."""

    key: str
    seed: int
    tests: tuple[tuple[float, ...], ...]  # ((rpm, Nm), ...) - seed-0 recordings except the training point itself
    engine: str = "default"  # SIM_ENGINES key; only the multi-condition model runs on the others


def plan(s: StudySettings) -> list[Job]:
    """Training runs of the study, longest first (they are spread over workers)."""
    jobs = [Job("multi", seed, tuple(s.grid_test_points) + tuple(s.grid_points), engine)
            for engine in s.engines for seed in s.grid_seeds]
    for key in ("va", "synth24", "alpha", "omega", "synth8", "va_paper"):
        jobs.append(Job(key, s.seeds[0], tuple(s.test_points)))
    for seed in s.seeds[1:]:
        for key in KEY_ROWS:
            if key in PAPER_PROTOCOL and seed not in s.seeds[:3]:
                continue  # the comparison row: three seeds are enough
            jobs.append(Job(key, seed, (tuple(s.train_point),)))
    return jobs


def job_settings(s: StudySettings, key: str, seed: int) -> TrainSettings:
    """The :class:`~crankpress.model.workflow.TrainSettings` of a study job (``key`` of
    :data:`ROWS` or ``"multi"``; ``seed`` the weight seed).

    A single-point row trains on cycles ``0 .. train_cycles-1`` (the paper-protocol rows:
    one block of ``block_cycles``, repeated), validates on the next ``val_cycles`` and
    tests from ``test_from`` on. The multi-condition model (``"multi"``) trains on cycles
    ``0 .. grid_train_per_point-1`` of each grid point, in blocks interleaved point by point,
    validates on the next ``grid_val_per_point`` of each (together) and tests on the rest,
    learning on ``grid_prior``. The demo trains its multi-condition model by these settings too.
    """
    common: dict[str, Any] = dict(hidden=s.hidden, input_delay=s.input_delay, output_delay=s.output_delay,
                                  epochs=s.epochs, block_cycles=s.block_cycles, mu=s.mu, alpha_rate=s.alpha_rate,
                                  seed=seed)
    if key == "multi":
        return TrainSettings(inputs=MULTI[2], train_cycles=s.grid_train_per_point, val_cycles=s.grid_val_per_point,
                             gap=0, schedule=s.schedule, prior=parse_prior(s.grid_prior),
                             velocity_scale=s.grid_velocity_scale, **common)
    _, inputs, hidden = ROWS[key]
    train, schedule = (s.block_cycles, "repeat") if key in PAPER_PROTOCOL else (s.train_cycles, s.schedule)
    if train + s.val_cycles > s.test_from:
        raise ValueError(f"{train} training + {s.val_cycles} validation cycles do not fit before test cycle "
                         f"{s.test_from}")
    return TrainSettings(inputs=inputs, train_cycles=train, val_cycles=s.val_cycles,
                         gap=s.test_from - train - s.val_cycles, schedule=schedule, prior=None,
                         **{**common, "hidden": hidden or s.hidden})


def _physical_on_alpha(cs_train: CycleSet, split: Split, cs_test: CycleSet, index: np.ndarray) -> dict[str, Any]:
    """The physical inverse fitted on the processed acceleration (for rows without it)."""
    from .model.baselines import PhysicalInverse

    theta0 = cycle_theta0_deg(cs_train)
    phys = PhysicalInverse(geometry=cs_train.engine.corrected_geometry(), input_index=0, theta0_deg=theta0,
                           step_deg=cs_train.step_deg)
    phys.fit(cs_train.alpha_rad_s2[split.train][..., None], cs_train.merged_bar[split.train])
    p = phys.predict(cs_test.alpha_rad_s2[..., None])[index]
    return summarise(cycle_errors(p, cs_test.merged_bar[index], theta0_deg=cycle_theta0_deg(cs_test),
                                  step_deg=cs_test.step_deg, firing_tdc_deg=cs_test.firing_tdc_deg,
                                  window_deg=cs_test.owner_window_deg,
                                  geometry=cs_test.engine.corrected_geometry(),
                                  p_cyl_meas_bar=cs_test.pressure_bar[index]))


def _stability(curves: dict[str, Any], bundle: Bundle) -> dict[str, Any]:
    """Is RAGD finite and bounded over every epoch?"""
    c = curves[K.RAGD.label]
    tr = np.asarray(c["train_rmse_bar"], dtype=float)
    jac = np.asarray(c["max_jacobian_norm"], dtype=float)
    W, V = bundle.model.W, bundle.model.V
    w_ok = bool(np.all(np.isfinite(W)) and np.all(np.isfinite(V)))
    return {"epochs_run": int(np.isfinite(tr).sum()), "all_finite": bool(np.all(np.isfinite(tr)) and w_ok),
            "max_train_rmse_bar": float(np.nanmax(tr)), "last_train_rmse_bar": float(tr[-1]),
            "max_jacobian_norm": float(np.nanmax(jac)),
            "max_abs_weight": float(max(np.abs(W).max(), np.abs(V).max()))}


def run_job(job: Job, s: StudySettings, paths: dict[str, dict[Point, str]]) -> dict[str, Any]:
    """Train one job and score it; returns plain data (picklable, JSON-able).

    ``paths``: engine -> {(rpm, Nm, seed): processed file} (:func:`prepare_recordings`).
    """
    from .model.baselines import PhysicalInverse
    from .process.dataset import load_cycles

    files = paths[job.engine]
    t0 = time.perf_counter()
    loaded: dict[Point, CycleSet] = {}

    def cycles_at(rpm: float, nm: float, seed: int) -> CycleSet:
        k = (float(rpm), float(nm), int(seed))
        if k not in loaded:
            loaded[k] = load_cycles(files[k])
        return loaded[k]

    ts = job_settings(s, job.key, job.seed)
    if job.key == "multi":
        sets = [cycles_at(rpm, nm, GRID_DATA_SEED) for rpm, nm in s.grid_points]
        names, home = [f"{rpm:g} rpm {nm:g} Nm" for rpm, nm in s.grid_points], None
    else:
        sets, home = [cycles_at(*s.train_point, job.seed)], tuple(s.train_point)
        names = [f"{home[0]:g} rpm {home[1]:g} Nm, seed {job.seed}"]
    t = train_recordings(sets, ts, names=names)
    bundle, cs, split = t.trained, t.cycles, t.split
    phys = bundle.estimators.get(K.PHYSICAL_INVERSE)
    assert phys is None or isinstance(phys, PhysicalInverse)
    best_epoch = bundle.best_epoch
    assert best_epoch is not None  # a trained bundle has its curves
    t_train = time.perf_counter() - t0
    results = []
    for rpm, nm in job.tests:
        at_home = home is not None and (float(rpm), float(nm)) == home
        if job.key == "multi" and (rpm, nm) in [tuple(p) for p in s.grid_points]:
            # a trained grid point: score only its cycles after the training and validation ones
            i = [tuple(p) for p in s.grid_points].index((rpm, nm))
            ct, index, scope = t.sets[i], t.parts[i].test, "unseen cycles of a trained point"
        elif at_home:
            ct, index, scope = cs, split.test, "unseen cycles of the training recording"
        else:
            ct = cycles_at(rpm, nm, 0 if job.key != "multi" else GRID_DATA_SEED)
            index, scope = np.arange(len(ct)), "all cycles (recording not trained on)"
        summ, _ = evaluate(bundle, ct, index)
        if K.PHYSICAL_INVERSE not in summ:
            summ[K.PHYSICAL_INVERSE] = _physical_on_alpha(cs, split, ct, index)
            summ[K.PHYSICAL_INVERSE]["note"] = "on the processed acceleration"
        summ = {m.label: summ[m] for m in METHODS}
        results.append({"rpm": float(rpm), "nm": float(nm), "scope": scope, "n_cycles": int(len(index)),
                        "summaries": summ})
    return {"job": asdict(job), "inputs": list(ts.inputs), "hidden": ts.hidden,
            "n_train": int(len(split.train)), "n_val": int(len(split.val)),
            "best_epoch": int(best_epoch),
            "tf_best_epoch": int(bundle.curves.get(f"{K.TEACHER_FORCED.value}_best_epoch", 0)),
            "stability": _stability(bundle.curves, bundle),
            "physical_inverse": None if phys is None else
            {"inertia_kg_m2": phys.inertia_kg_m2, "eps_fraction": phys.eps_fraction},
            "scaling": bundle.model.scaling.to_dict(),
            "train_s": t_train, "total_s": time.perf_counter() - t0, "results": results}


def _worker_init() -> None:
    os.environ["NUMBA_NUM_THREADS"] = "1"
    os.environ.setdefault("OMP_NUM_THREADS", "1")


def run_study(s: StudySettings, progress: bool = True, log: Callable[[str], None] | None = print) -> Study:
    """Prepare the recordings, run every job (``s.jobs`` processes), write the report."""
    from tqdm import tqdm

    t0 = time.perf_counter()
    engines = list(dict.fromkeys(("default", *s.engines)))
    n_rec = sum(len(recording_points(s, e)) for e in engines)
    with tqdm(total=n_rec, desc="recordings", unit="point", disable=None if progress else True) as bar:
        paths = {e: prepare_recordings(s, progress=lambda name: (bar.set_postfix_str(name), bar.update(1)), engine=e)
                 for e in engines}
    t_rec = time.perf_counter() - t0
    jobs = plan(s)
    out = []
    with tqdm(total=len(jobs), desc="training", unit="model", disable=None if progress else True) as bar:
        if s.jobs <= 1:
            for job in jobs:
                bar.set_postfix_str(f"{job.key} seed {job.seed} {job.engine}")
                out.append(run_job(job, s, paths))
                bar.update(1)
        else:
            with ProcessPoolExecutor(max_workers=s.jobs, initializer=_worker_init) as ex:
                futs = [ex.submit(run_job, job, s, paths) for job in jobs]
                for f in futs:
                    r = f.result()
                    out.append(r)
                    bar.set_postfix_str(f"{r['job']['key']} seed {r['job']['seed']} {r['job']['engine']} done")
                    bar.update(1)
    study = {"settings": asdict(s), "results": out, "recordings_s": t_rec,
             "processed_files": sorted(Path(p).name for p in paths["default"].values()),
             "engines": {e: _engine_info(s, e) for e in engines},
             "total_s": time.perf_counter() - t0, "machine": _machine()}
    text = write_report(study)
    from .recording.output import atomic_outputs

    report, data = Path(s.output), Path(s.output).with_suffix(".json")
    with atomic_outputs([report, data], overwrite=True, what="a study report") as (tmp_report, tmp_data):
        tmp_report.write_text(text)
        tmp_data.write_text(json.dumps(_jsonable(study), indent=1))
    if log:
        log(summary_text(study))
    return study


def _engine_info(s: StudySettings, engine: str) -> dict[str, Any]:
    """Report data of an engine: label, simulator settings, and the TDC offset measured."""
    info = {"label": engine_label(engine), "sim_config": SIM_ENGINES[engine],
            "index_angle_deg": sim_config(engine).encoder.index_angle_deg}
    path = engine_work_dir(s, engine) / "engine.toml"
    if path.exists():
        from .engine_description import load_engine

        info["tdc_offset_deg"] = load_engine(path).tdc_offset_deg
        info["index_guess_deg"] = index_guess_deg(engine)
    return info


def _machine() -> str:
    import numba

    return (f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, Python "
            f"{platform.python_version()}, numba {numba.__version__}, numpy {np.__version__}")


def _jsonable(o: Any) -> Any:
    if isinstance(o, dict):
        return {str(k): _jsonable(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_jsonable(v) for v in o]
    if isinstance(o, (np.floating, float)):
        return None if not math.isfinite(float(o)) else float(o)
    if isinstance(o, np.integer):
        return int(o)
    return o


# ---------------------------------------------------------------- report
PAPER_TABLE = """\
| case (trained at 1000 rpm 10 Nm) | mean Pmax err % | 2s Pmax % | mean theta_max err deg | 2s theta deg |
|---|---|---|---|---|
| synthesised acceleration, same point | 5.3 | 9.1 | 1.7 | 3.4 |
| synthesised, 1000 rpm 20 Nm | 7.7 | 12.9 | 3.8 | 4.8 |
| synthesised, 1500 rpm 10 Nm | 33.6 | 10.3 | 4.3 | 1.4 |

* Measured acceleration, same point, 24 hidden neurons: Pmax typically within 10 %, theta_max about
  +-2 deg (best epoch 82). 8 hidden neurons trained poorly; 24 converged early.
* Measured velocity alone: less accurate, faster and more robust training.
* Velocity + acceleration: as accurate as acceleration, fastest and most robust (epoch 27).
* The paper's own target: Pmax within 4 %, theta_max within +-2 deg.
* (The paper's "mean Pmax err" is read here as our mean of |error|; its 2s as our 2 sigma.)
"""

_COLS = (("mean abs Pmax err %", "pmax_err_pct", "mean_abs", "{:.2f}"),
         ("Pmax bias %", "pmax_err_pct", "mean", "{:+.2f}"),
         ("2s Pmax %", "pmax_err_pct", "two_sigma", "{:.2f}"),
         ("mean abs theta err deg", "theta_err_deg", "mean_abs", "{:.2f}"),
         ("theta bias deg", "theta_err_deg", "mean", "{:+.2f}"),
         ("2s theta deg", "theta_err_deg", "two_sigma", "{:.2f}"),
         ("MSE bar^2", "mse_bar2", "mean", "{:.2f}"), ("corr Pmax", "pmax_corr", None, "{:.3f}"),
         ("mean abs IMEP err %", "imep_err_pct", "mean_abs", "{:.2f}"),
         ("IMEP bias %", "imep_err_pct", "mean", "{:+.2f}"),
         ("mean abs MFB50 err deg", "mfb50_err_deg", "mean_abs", "{:.2f}"))


def _val(summary: dict[str, Any], key: str, sub: str | None) -> float:
    """A figure of a summary; NaN when absent (results written before the figure existed)."""
    v = summary.get(key) if sub is None else (summary.get(key) or {}).get(sub)
    return float(v) if v is not None else float("nan")


def _fmt(v: float, f: str) -> str:
    return "-" if not np.isfinite(v) else f.format(v)


def _grid_seeds(s: dict[str, Any]) -> list[int]:
    """Weight seeds of the multi-condition model (older results: the first seed)."""
    return list(s.get("grid_seeds") or s["seeds"][:1])


def _seed_shown(s: dict[str, Any], key: str) -> int:
    """The seed whose run fills the summary and full tables."""
    return _grid_seeds(s)[0] if key == "multi" else s["seeds"][0]


def _label(key: str) -> str:
    return MULTI[1] if key == "multi" else ROWS[key][0]


def _point(r: dict[str, Any]) -> str:
    return f"{r['rpm']:g} rpm {r['nm']:g} Nm"


def _find(study: Study, key: str, seed: int, engine: str = "default") -> dict[str, Any] | None:
    for r in study["results"]:
        if r["job"]["key"] == key and r["job"]["seed"] == seed and r["job"].get("engine", "default") == engine:
            return r
    return None


def _result_at(job_result: dict[str, Any] | None, rpm: float, nm: float) -> dict[str, Any]:
    for r in job_result["results"] if job_result is not None else ():
        if r["rpm"] == float(rpm) and r["nm"] == float(nm):
            return r
    raise KeyError(f"the study's results have no job result at {rpm:g} rpm {nm:g} Nm")


class Criterion(NamedTuple):
    """An acceptance row of the report."""

    criterion: str
    measured: str   # the value text
    met: bool


def acceptance(study: Study) -> list[Criterion]:
    """The accuracy acceptance items (:class:`Criterion` rows)."""
    s = study["settings"]
    seeds = s["seeds"]
    tp = tuple(s["train_point"])
    rows = []

    def figs(key, seed, method=RAGD):
        jr = _find(study, key, seed)
        sm = _result_at(jr, *tp)["summaries"][method]
        return (_val(sm, "pmax_err_pct", "mean_abs"), _val(sm, "theta_err_deg", "mean_abs"),
                _val(sm, "pmax_corr", None), _val(sm, "pmax_err_pct", "two_sigma"),
                _val(sm, "theta_err_deg", "two_sigma"), _val(sm, "mse_bar2", "mean"))

    for seed in seeds:
        p, t, c, *_ = figs("synth24", seed)
        rows.append(Criterion(
            f"synthesised acceleration (24 hidden), 1000/10, seed {seed}: <= 4 % / <= 2 deg / corr >= 0.9",
            f"{p:.2f} % / {t:.2f} deg / {c:.3f}", p <= 4 and t <= 2 and c >= 0.9))
    for seed in seeds:
        p, t, c, s2p, s2t, mse = figs("va", seed)
        a = figs("va", seed, AVERAGE)
        bias = [_val(_result_at(_find(study, "va", seed), *tp)["summaries"][m], k, "mean")
                for m in (RAGD, AVERAGE) for k in ("pmax_err_pct", "theta_err_deg")]
        better = p < a[0] and t < a[1] and s2p < a[3] and s2t < a[4] and mse < a[5]
        rows.append(Criterion(f"velocity + acceleration (record -> process), 1000/10, seed {seed}: "
                     "<= 5 % / <= 2 deg / corr >= 0.8, "
                     "better than the average cycle on every figure (mean abs and 2s of Pmax and angle errors, MSE)",
                     f"{p:.2f} % / {t:.2f} deg / {c:.3f} (average cycle {a[0]:.2f} % / {a[1]:.2f} deg, "
                     f"2s {a[3]:.1f} % / "
                     f"{a[4]:.1f} deg, MSE {a[5]:.2f}; RAGD 2s {s2p:.1f} % / {s2t:.1f} deg, MSE {mse:.2f}; bias, not "
                     f"counted: RAGD {bias[0]:+.2f} % / {bias[1]:+.2f} deg, average cycle {bias[2]:+.2f} % / "
                     f"{bias[3]:+.2f} deg)",
                     p <= 5 and t <= 2 and c >= 0.8 and better))
    runs = [(sd, _find(study, "multi", sd)) for sd in _grid_seeds(s)]
    runs = [(sd, jr) for sd, jr in runs if jr is not None]
    if runs:
        lo = min(p[0] for p in s["grid_points"])
        hi = max(p[0] for p in s["grid_points"])
        for rpm, nm in s["grid_test_points"]:
            if lo < rpm < hi:
                sms = [_result_at(jr, rpm, nm)["summaries"][RAGD] for _, jr in runs]
                ps = [_val(sm, "pmax_err_pct", "mean_abs") for sm in sms]
                txt = ", ".join(f"seed {sd}: {p:.2f} % (bias {_val(sm, 'pmax_err_pct', 'mean'):+.2f})"
                                for (sd, _), p, sm in zip(runs, ps, sms))
                rows.append(Criterion(f"multi-condition model at unseen {rpm:g} rpm {nm:g} Nm: <= 8 % "
                             f"(every weight seed, {len(runs)})", txt, all(p <= 8 for p in ps)))
    st = [r["stability"] for r in study["results"]]
    ok = all(x["all_finite"] for x in st) and all(x["epochs_run"] == s["epochs"] for x in st)
    rows.append(Criterion(f"RAGD finite and bounded for {s['epochs']} epochs in every configuration ({len(st)} runs)",
                 f"max online RMSE {max(x['max_train_rmse_bar'] for x in st):.2f} bar, max |weight| "
                 f"{max(x['max_abs_weight'] for x in st):.2f}, "
                 f"max Jacobian norm {max(x['max_jacobian_norm'] for x in st):.0f}",
                 ok))
    return rows


#: The figures on which RAGD is compared with the baselines: (name, key, sub, higher is better).
MAP_FIGURES = (("mean abs Pmax err %", "pmax_err_pct", "mean_abs", False),
               ("mean abs theta err deg", "theta_err_deg", "mean_abs", False),
               ("MSE bar^2", "mse_bar2", "mean", False), ("corr Pmax", "pmax_corr", None, True),
               ("mean abs IMEP err %", "imep_err_pct", "mean_abs", False),
               ("mean abs MFB50 err deg", "mfb50_err_deg", "mean_abs", False))
#: Issue 16's targets: at a trained point (unseen cycles) and at an unseen point inside the
#: trained speed and load range, every weight seed.
TRAINED_TARGET = {"pmax_pct": 2.0, "theta_deg": 0.5, "corr": 0.95}
INSIDE_TARGET = {"pmax_pct": 5.0, "theta_deg": 1.5}


def _engines(s: dict[str, Any]) -> list[str]:
    return list(s.get("engines") or ("default",))


def _multi_runs(study: Study, engine: str) -> list[tuple[int, dict[str, Any]]]:
    runs = [(sd, _find(study, "multi", sd, engine)) for sd in _grid_seeds(study["settings"])]
    return [(sd, jr) for sd, jr in runs if jr is not None]


def inside_points(s: dict[str, Any]) -> list[tuple[float, ...]]:
    """Test points of the multi-condition model strictly inside the trained speed and load range."""
    rpms = [p[0] for p in s["grid_points"]]
    nms = [p[1] for p in s["grid_points"]]
    return [tuple(p) for p in s["grid_test_points"]
            if min(rpms) < p[0] < max(rpms) and min(nms) < p[1] < max(nms)]


def map_acceptance(study: Study) -> list[Criterion]:
    """Issue 16's accuracy items (:class:`Criterion` rows), per engine, every weight seed."""
    s = study["settings"]
    rows = []
    for engine in _engines(s):
        runs = _multi_runs(study, engine)
        if not runs:
            continue
        name = study.get("engines", {}).get(engine, {}).get("label", f"engine {engine}")

        def figs(jr, rpm, nm, m=RAGD):
            sm = _result_at(jr, rpm, nm)["summaries"][m]
            return (_val(sm, "pmax_err_pct", "mean_abs"), _val(sm, "theta_err_deg", "mean_abs"),
                    _val(sm, "pmax_corr", None))

        t = TRAINED_TARGET
        for rpm, nm in s["grid_points"]:
            f = [figs(jr, rpm, nm) for _, jr in runs]
            ok = all(p <= t["pmax_pct"] and th <= t["theta_deg"] and c >= t["corr"] for p, th, c in f)
            rows.append(Criterion(f"{name}, multi-condition model at trained point {rpm:g}/{nm:g}, unseen cycles: "
                         f"<= {t['pmax_pct']:g} % / <= {t['theta_deg']:g} deg / r >= {t['corr']:g}, "
                         f"every weight seed ({len(runs)})",
                         "; ".join(f"seed {sd}: {p:.2f} % / {th:.2f} deg / {c:.3f}"
                                   for (sd, _), (p, th, c) in zip(runs, f)), ok))
        t = INSIDE_TARGET
        for rpm, nm in inside_points(s):
            f = [figs(jr, rpm, nm) for _, jr in runs]
            ok = all(p <= t["pmax_pct"] and th <= t["theta_deg"] for p, th, _ in f)
            rows.append(Criterion(f"{name}, multi-condition model at unseen {rpm:g}/{nm:g} (inside the trained range): "
                         f"<= {t['pmax_pct']:g} % / <= {t['theta_deg']:g} deg, every weight seed ({len(runs)})",
                         "; ".join(f"seed {sd}: {p:.2f} % / {th:.2f} deg"
                                   for (sd, _), (p, th, _) in zip(runs, f)), ok))
        lost = beaten_by(study, engine)
        n = len(runs) * len(_result_points(runs)) * 2 * len(MAP_FIGURES)
        rows.append(Criterion(f"{name}: RAGD beats the average cycle and the inverse model on every figure "
                     f"({', '.join(f[0] for f in MAP_FIGURES)}) at every point, every weight seed",
                     (f"lost {len(lost)} of {n} comparisons (where and why: *Where RAGD does not beat the "
                      "baselines* below)") if lost else f"won all {n} comparisons", not lost))
    return rows


def why_not_met(study: Study) -> str:
    """The paragraph under issue 16's acceptance rows, computed from the results: the measured
    ranges (RAGD, the inverse model and, where scored, the lagged inverse, at the trained and
    the unseen points), which comparisons RAGD loses, and what its prior contributes."""
    s = study["settings"]
    trained = [tuple(p) for p in s["grid_points"]]
    unseen = inside_points(s)

    def rng(engine, pts, method, key):
        v = [_val(_result_at(jr, *p)["summaries"].get(method, {}), key, "mean_abs")
             for _, jr in _multi_runs(study, engine) for p in pts]
        v = [x for x in v if np.isfinite(x)]
        if not v:
            return "-"
        return f"{min(v):.2f}" if f"{min(v):.2f}" == f"{max(v):.2f}" else f"{min(v):.2f}-{max(v):.2f}"

    parts, lost_text, prior_text, swings, all_lost = [], [], [], [], []
    for engine in _engines(s):
        runs = _multi_runs(study, engine)
        if not runs:
            continue
        methods = [m for m in (RAGD, INVERSE, LAGGED)
                   if m in _result_at(runs[0][1], *trained[0])["summaries"]]
        f = {(m, w, k): rng(engine, pts, m, k) for m in methods
             for w, pts in (("trained", trained), ("unseen", unseen))
             for k in ("pmax_err_pct", "theta_err_deg", "imep_err_pct")}
        parts.append(f"engine {engine}: " + "; ".join(
            f"{m} {f[m, 'unseen', 'pmax_err_pct']} % / {f[m, 'unseen', 'theta_err_deg']} deg at the unseen "
            f"point(s), {f[m, 'trained', 'pmax_err_pct']} % / {f[m, 'trained', 'theta_err_deg']} deg at the "
            f"trained points (net IMEP {f[m, 'unseen', 'imep_err_pct']} and {f[m, 'trained', 'imep_err_pct']} %)"
            for m in methods))
        inv = {w: [_val(_result_at(jr, *p)["summaries"][INVERSE], "pmax_err_pct", "mean_abs")
                   for _, jr in runs for p in pts] for w, pts in (("trained", trained), ("unseen", unseen))}
        if inv["unseen"] and min(inv["unseen"]) > 3.0 * max(inv["trained"]):
            swings.append(engine)
        lost = beaten_by(study, engine)
        all_lost += [(x, (x.rpm, x.nm) in trained) for x in lost]
        if lost:
            groups: dict[tuple[str, str], int] = {}
            for x in lost:
                groups[(x.baseline, x.figure)] = groups.get((x.baseline, x.figure), 0) + 1
            n_each = len(runs) * len(_result_points(runs))
            lost_text.append(f"engine {engine}: " + ", ".join(
                f"to the {base} on {fname} in {k} of {n_each}" for (base, fname), k in sorted(groups.items())))
        if LAGGED in methods:
            wins = n = 0
            for _, jr in runs:
                for r in jr["results"]:
                    for _, key, sub, higher in MAP_FIGURES:
                        mine = _val(r["summaries"][RAGD], key, sub)
                        other = _val(r["summaries"][LAGGED], key, sub)
                        if np.isfinite(other):
                            n += 1
                            wins += bool(np.isfinite(mine) and (mine > other if higher else mine < other))
            prior_text.append(f"engine {engine}: better than its prior alone in {wins} of {n} comparisons")
    text = ("Measured (mean of |error| per seed and point, the range over the weight seeds and points): "
            + "; ".join(parts) + ". ")
    if lost_text:
        text += ("RAGD loses (seed-point pairs) " + "; ".join(lost_text) + " (table *Where RAGD does not beat the "
                 "baselines* below). ")
        integral = ("mean abs IMEP err %", "mean abs MFB50 err deg", "MSE bar^2")
        inv_trained = [x for x, at_trained in all_lost if x.baseline == INVERSE and at_trained]
        if inv_trained and all(x.figure in integral for x in inv_trained):
            text += ("Why, against the inverse model at the trained points: it is fitted at order 3 on those very "
                     "points and follows their low-pressure part a little better, and net IMEP, MFB50 and the MSE "
                     "weigh the whole stroke, where a bias of a few hundredths of a bar counts. ")
        elif inv_trained:
            gap = max((x.ragd - x.value for x in inv_trained if x.figure == "mean abs theta err deg"), default=0.0)
            text += ("Why, against the inverse model at the trained points: it is fitted at order 3 on those very "
                     "points and follows their low-pressure part a little better (net IMEP, MFB50, MSE weigh the "
                     "whole stroke)" + (f"; the angle losses are within {gap:.2f} deg" if gap else "") + ". ")
        avg = [x for x, _ in all_lost if x.baseline == AVERAGE]
        if avg:
            vals = []
            for fname, unit in (("mean abs IMEP err %", "%"), ("mean abs MFB50 err deg", "deg")):
                v = [x.value for x in avg if x.figure == fname]
                if v:
                    vals.append(f"{fname.split()[2]} {min(v):.2f}-{max(v):.2f} {unit}")
            text += ("Why, against the average cycle: where it wins, its error is the cycle-to-cycle spread of the "
                     f"figure ({', '.join(vals) or 'other figures'}), which the reconstruction's own small bias "
                     "over the stroke can reach; it carries no cycle-by-cycle information. ")
    if prior_text:
        text += ("RAGD learns on the lagged inverse (docs/model.md, *RAGD on a prior*), and most of its accuracy "
                 "is the prior's: the network is " + "; ".join(prior_text) + ", on the same figures; the lagged "
                 "inverse is scored beside it in the tables below so that this stays visible. ")
    if swings:
        text += (f"On engine(s) {', '.join(swings)} the inverse model is more than three times worse at the unseen "
                 "point(s) than at any trained point: its polynomial in the pooled speeds is fitted at two speeds "
                 "only and swings between them. ")
    text += "docs/model.md (*Issue 16: one model across the map*) records what was tried.\n"
    return text


def _result_points(runs: list[tuple[int, dict[str, Any]]]) -> list[tuple[float, float]]:
    return [(r["rpm"], r["nm"]) for r in runs[0][1]["results"]]


class Lost(NamedTuple):
    """A comparison RAGD loses to a baseline (:func:`beaten_by`)."""

    seed: int
    rpm: float
    nm: float
    figure: str       # name of a figure of MAP_FIGURES
    ragd: float       # RAGD's value of it
    baseline: str     # the baseline's label
    value: float      # the baseline's value


def beaten_by(study: Study, engine: str) -> list[Lost]:
    """Every comparison (:class:`Lost`) where a baseline does better than RAGD on a figure of
    :data:`MAP_FIGURES` (the average cycle has no correlation)."""
    out: list[Lost] = []
    for sd, jr in _multi_runs(study, engine):
        for r in jr["results"]:
            for fname, key, sub, higher in MAP_FIGURES:
                mine = _val(r["summaries"][RAGD], key, sub)
                for base in (AVERAGE, INVERSE):
                    other = _val(r["summaries"][base], key, sub)
                    if not np.isfinite(other):
                        continue  # a figure the baseline has none of (the average cycle's correlation)
                    worse = (not np.isfinite(mine)) or (mine < other if higher else mine > other)
                    if worse:
                        out.append(Lost(sd, r["rpm"], r["nm"], fname, mine, base, other))
    return out


def _map_tables(study: Study) -> str:
    """Per engine: the multi-condition model at every point, mean over weight seeds (min .. max),
    RAGD beside the average cycle and the inverse model; then where RAGD loses."""
    s = study["settings"]
    L = []
    for engine in _engines(s):
        runs = _multi_runs(study, engine)
        if not runs:
            continue
        info = study.get("engines", {}).get(engine, {})
        L.append(f"### {info.get('label', f'engine {engine}')}\n")
        if info.get("sim_config"):
            L.append("Simulator settings that differ from the built-in test bed: "
                     + "; ".join(f"{sec}: " + ", ".join(f"{k} = {v}" for k, v in vals.items())
                                 for sec, vals in info["sim_config"].items()) + ".\n")
        if "tdc_offset_deg" in info:
            L.append(f"The index lies {info['index_angle_deg']:g} deg after the firing TDC of cylinder 1 (simulator "
                     f"truth). As on a test bed, the study measured it: {MOTORED_CYCLES} motored cycles at "
                     f"{MOTORED_RPM:g} rpm, `crankpress tdc`'s thermodynamic loss-angle method (windows centred on "
                     f"a first guess of {info['index_guess_deg']:g} deg) gave tdc_offset_deg = "
                     f"{info['tdc_offset_deg']:.3f} (error {info['tdc_offset_deg'] - info['index_angle_deg']:+.3f} "
                     "deg); every recording of this engine was processed with that engine description "
                     "(`engine.toml` in its work folder).\n")
        L.append(f"Weight seeds {', '.join(str(sd) for sd, _ in runs)}; each cell: mean over the seeds (min .. max). "
                 "Points in *italics* are unseen operating points (all cycles of recordings never trained on); "
                 "the others are unseen cycles of the trained points.\n")
        L.append("| point | method | " + " | ".join(f[0] for f in MAP_FIGURES) + " |")
        L.append("|---|---|" + "---|" * len(MAP_FIGURES))
        trained = [tuple(p) for p in s["grid_points"]]
        for rpm, nm in _result_points(runs):
            pt = f"{rpm:g}/{nm:g}" if (rpm, nm) in trained else f"*{rpm:g}/{nm:g}*"
            for m in (RAGD, AVERAGE, INVERSE, LAGGED):
                if m not in _result_at(runs[0][1], rpm, nm)["summaries"]:
                    continue  # results of a study before the lagged inverse existed
                cells = []
                for _, key, sub, _ in MAP_FIGURES:
                    v = np.array([_val(_result_at(jr, rpm, nm)["summaries"][m], key, sub) for _, jr in runs])
                    f = "{:.3f}" if key == "pmax_corr" else "{:.2f}"
                    cells.append("-" if not np.all(np.isfinite(v)) else
                                 f"{f.format(v.mean())} ({f.format(v.min())} .. {f.format(v.max())})")
                L.append(f"| {pt} | {m} | " + " | ".join(cells) + " |")
        L.append("")
        lost = beaten_by(study, engine)
        if lost:
            L.append(f"Where RAGD does not beat the baselines ({len(lost)} comparisons of "
                     f"{len(runs) * len(_result_points(runs)) * 2 * len(MAP_FIGURES)}): per baseline, point and "
                     "figure, the weight seeds where it does better than RAGD, and both values (mean over those "
                     "seeds).\n")
            L.append("| baseline | point | figure | seeds | RAGD | baseline |\n|---|---|---|---|---|---|")
            groups: dict[tuple[str, float, float, str], list[tuple[int, float, float]]] = {}
            for x in lost:
                groups.setdefault((x.baseline, x.rpm, x.nm, x.figure), []).append((x.seed, x.ragd, x.value))
            for (base, rpm, nm, fname), items in groups.items():
                mine = np.array([m for _, m, _ in items], dtype=float)
                L.append(f"| {base} | {rpm:g}/{nm:g} | {fname} | {','.join(str(sd) for sd, _, _ in items)} | "
                         f"{_fmt(float(np.mean(mine)) if np.all(np.isfinite(mine)) else np.nan, '{:.2f}')} | "
                         f"{np.mean([o for _, _, o in items]):.2f} |")
            L.append("")
    return "\n".join(L)


def _spread_rows(study: Study) -> str:
    seeds = study["settings"]["seeds"]
    tp = tuple(study["settings"]["train_point"])
    lines = ["| row | method | " + " | ".join(c[0] for c in _COLS) + " |",
             "|---|---|" + "---|" * len(_COLS)]
    for key in KEY_ROWS:
        have = [sd for sd in seeds if _find(study, key, sd) is not None]
        for m in LABELS:
            cells = []
            for _, k, sub, f in _COLS:
                v = np.array([_val(_result_at(_find(study, key, sd), *tp)["summaries"].get(m, {}), k, sub)
                              for sd in have])
                cells.append("-" if not np.all(np.isfinite(v)) else
                             f"{f.format(v.mean())} ({f.format(v.min())} .. {f.format(v.max())})")
            lines.append(f"| {_label(key)} (seeds {','.join(map(str, have))}) | {m} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _multi_seed_section(study: Study, engine: str = "default") -> str:
    """The multi-condition model for every weight seed: RAGD at each of its test points."""
    s = study["settings"]
    runs = _multi_runs(study, engine)
    if not runs:
        return ""
    pts = [(r["rpm"], r["nm"]) for r in runs[0][1]["results"]]
    name = study.get("engines", {}).get(engine, {}).get("label", f"engine {engine}")
    L = [f"## Multi-condition model over weight seeds ({', '.join(str(sd) for sd, _ in runs)}), {name}\n",
         f"The same recordings (simulator seed {GRID_DATA_SEED}) and protocol; only the weight-initialisation "
         "seed differs. Each cell: RAGD mean |Pmax err| % (Pmax bias %) / mean |theta err| deg; the first "
         f"{len(s['grid_test_points'])} columns are the unseen operating points, the others unseen cycles of "
         "the trained points.\n",
         "| weight seed | best epoch | " + " | ".join(f"{rpm:g}/{nm:g}" for rpm, nm in pts) + " |",
         "|---|---|" + "---|" * len(pts)]
    for sd, jr in runs:
        cells = []
        for rpm, nm in pts:
            sm = _result_at(jr, rpm, nm)["summaries"][RAGD]
            cells.append(f"{_fmt(_val(sm, 'pmax_err_pct', 'mean_abs'), '{:.2f}')} "
                         f"({_fmt(_val(sm, 'pmax_err_pct', 'mean'), '{:+.2f}')}) / "
                         f"{_fmt(_val(sm, 'theta_err_deg', 'mean_abs'), '{:.2f}')}")
        L.append(f"| {sd} | {jr['best_epoch']} | " + " | ".join(cells) + " |")
    L.append("")
    return "\n".join(L) + "\n"


def write_report(study: Study) -> str:
    """The markdown report of a study."""
    s = study["settings"]
    seeds = s["seeds"]
    L = []
    L.append("# Results: the paper's study on the simulated test bed\n")
    if s["quick"]:
        L.append("**QUICK MODE (smoke test): tiny settings, the numbers mean nothing.**\n")
    L.append("Written by `crankpress study` (`core/study.py`); regenerate with the command under *Settings*. "
             "Every figure is measured on cycles the model never saw in training or epoch selection. "
             "Methods: **RAGD** (closed-loop NARX trained fully recurrently), **teacher forced** (same network "
             "trained series-parallel, used closed loop), **physical inverse** (torque equation solved for the "
             "firing cylinder's pressure, regularised near TDC; for the velocity-only row it is fitted on the "
             "processed acceleration of the same recording), **average cycle** (the training set's average "
             "cycle, repeated: no cycle-by-cycle information), **inverse model** (a Dunne & Bennett style "
             "regression of pressure on crank angle, speed, acceleration and jerk: Chebyshev bases per 1 or 6 deg "
             "angle window, ridge least squares, order and ridge chosen on the validation cycles), **lagged "
             "inverse** (the same regression at first order, per 1 deg, with the acceleration 2 to 90 deg earlier "
             "(10 lags) as more columns; the multi-condition RAGD learns on it as its prior, so its row shows "
             "what the network adds). Figures per "
             "cycle and cylinder: Pmax error "
             "(% of measured), angle-of-Pmax error (deg), pressure MSE over -30..+60 deg around firing TDC; "
             "mean of |error|, bias (mean) and 2 sigma; correlation over cycles of reconstructed vs measured "
             "Pmax (per cylinder, averaged; '-' for the constant average cycle); net IMEP error (% of measured) "
             "and MFB50 error (deg) of each cylinder cycle, the reconstructed window completed outside it by "
             "the measured cylinder pressure (docs/model.md, *Metrics*). No IMEP or MFB50 errors from crank "
             "kinematics on a multi-cylinder engine have been published, so these have no literature figure "
             "to compare with.\n")
    L.append("## Acceptance (accuracy items of issue 5)\n")
    L.append("| criterion | measured (RAGD, unseen cycles) | met |\n|---|---|---|")
    for row in acceptance(study):
        L.append(f"| {row.criterion} | {row.measured} | {'yes' if row.met else '**no**'} |")
    L.append("")
    rows16 = map_acceptance(study)
    if rows16:
        L.append("## Acceptance (accuracy items of issue 16): one model across the operating map, two engines\n")
        L.append("The multi-condition model (velocity + acceleration, trained on "
                 + ", ".join(f"{p[0]:g}/{p[1]:g}" for p in s["grid_points"])
                 + ") on each simulated engine, for every weight seed"
                 + ("; RAGD learns on the lagged inverse as its prior (the network models what the linear map "
                    "misses), and the lagged inverse alone is scored beside it"
                    if s.get("grid_prior", NO_PRIOR) != NO_PRIOR else "")
                 + "; the tables per engine are under *The multi-condition model on every engine*.\n")
        L.append("| criterion | measured (RAGD, unseen cycles) | met |\n|---|---|---|")
        for row in rows16:
            L.append(f"| {row.criterion} | {row.measured} | {'yes' if row.met else '**no**'} |")
        L.append("")
        L.append(why_not_met(study))

    L.append(f"## Summary (seed {seeds[0]}): RAGD beside the baselines, "
             "mean |Pmax err| % / mean |theta err| deg / corr Pmax / mean |IMEP err| % / mean |MFB50 err| deg\n")
    L.append("| model | trained on | tested at | cycles | " + " | ".join(LABELS) + " |")
    L.append("|---|---|---|---|" + "---|" * len(LABELS))
    order = ["synth8", "synth24", "alpha", "omega", "va", "va_paper", "multi"]
    summary_rows = [(k, "default") for k in order] + [("multi", e) for e in _engines(s) if e != "default"]
    for key, engine in summary_rows:
        jr = _find(study, key, _seed_shown(s, key), engine)
        if jr is None:
            continue
        trained = (f"{s['train_point'][0]:g}/{s['train_point'][1]:g}" if key != "multi"
                   else " + ".join(f"{p[0]:g}/{p[1]:g}" for p in s["grid_points"]))
        label = _label(key) + ("" if engine == "default" else f", engine {engine}")
        for r in jr["results"]:
            cells = []
            for m in LABELS:
                sm = r["summaries"].get(m, {})
                cells.append(f"{_fmt(_val(sm, 'pmax_err_pct', 'mean_abs'), '{:.2f}')} / "
                             f"{_fmt(_val(sm, 'theta_err_deg', 'mean_abs'), '{:.2f}')} / "
                             f"{_fmt(_val(sm, 'pmax_corr', None), '{:.3f}')} / "
                             f"{_fmt(_val(sm, 'imep_err_pct', 'mean_abs'), '{:.2f}')} / "
                             f"{_fmt(_val(sm, 'mfb50_err_deg', 'mean_abs'), '{:.2f}')}")
            L.append(f"| {label} | {trained} | {_point(r)} | {r['n_cycles']} | " + " | ".join(cells) + " |")
    L.append("")

    L.append(f"## Full tables (seed {seeds[0]})\n")
    for key in order:
        jr = _find(study, key, _seed_shown(s, key))
        if jr is None:
            continue
        L.append(f"### {_label(key)}\n")
        st = jr["stability"]
        L.append(f"Inputs {', '.join(jr['inputs'])}; {jr['hidden']} hidden neurons; {jr['n_train']} training cycles, "
                 f"{jr['n_val']} validation cycles; RAGD best epoch {jr['best_epoch']} of {s['epochs']}, teacher "
                 f"forced best epoch {jr['tf_best_epoch']}; RAGD finite over all {st['epochs_run']} epochs: "
                 f"{'yes' if st['all_finite'] else 'NO'} (online RMSE max {st['max_train_rmse_bar']:.2f} bar, last "
                 f"{st['last_train_rmse_bar']:.2f} bar; max |weight| {st['max_abs_weight']:.2f}); "
                 f"training + scoring {jr['total_s']:.0f} s.\n")
        for r in jr["results"]:
            L.append(f"**Tested at {_point(r)}** - {r['n_cycles']} {r['scope']}, "
                     f"COV of measured Pmax {r['summaries']['average cycle']['pmax_cov_pct']:.2f} %\n")
            L.append("| method | " + " | ".join(c[0] for c in _COLS) + " |")
            L.append("|---|" + "---|" * len(_COLS))
            for m in LABELS:
                sm = r["summaries"].get(m, {})
                L.append(f"| {m} | " + " | ".join(_fmt(_val(sm, k, sub), f) for _, k, sub, f in _COLS) + " |")
            L.append("")

    L.append(f"## Seed-to-seed spread (1000 rpm 10 Nm, seeds {', '.join(map(str, seeds))})\n")
    L.append("Seed *k* = simulator seed *k* (a different recording: cycle-to-cycle variation, sensor gains and "
             "noise) **and** weight-initialisation seed *k*; the same protocol otherwise. Each cell: mean over the "
             "seeds (min .. max). A rerun (e.g. the end-to-end demo) agrees with this study if it falls in "
             "these ranges.\n")
    L.append(_spread_rows(study))
    L.append("")
    L.append("| row | seed | best epoch | RAGD mean abs Pmax % | mean abs theta deg | corr | average cycle % |")
    L.append("|---|---|---|---|---|---|---|")
    for key in KEY_ROWS:
        for sd in seeds:
            jr = _find(study, key, sd)
            if jr is None:
                continue
            r = _result_at(jr, *s["train_point"])
            sm, av = r["summaries"][RAGD], r["summaries"][AVERAGE]
            L.append(f"| {_label(key)} | {sd} | {jr['best_epoch']} | {_val(sm, 'pmax_err_pct', 'mean_abs'):.2f} | "
                     f"{_val(sm, 'theta_err_deg', 'mean_abs'):.2f} | {_fmt(_val(sm, 'pmax_corr', None), '{:.3f}')} | "
                     f"{_val(av, 'pmax_err_pct', 'mean_abs'):.2f} |")
    L.append("")

    L.append(_multi_seed_section(study))
    tables = _map_tables(study)
    if tables:
        L.append("## The multi-condition model on every engine\n")
        L.append(tables)
        for engine in _engines(s):
            if engine != "default":
                L.append(_multi_seed_section(study, engine))
    L.append("## The paper's figures (docs/method.md section 9), for comparison\n")
    L.append(PAPER_TABLE)

    L.append("## Settings\n")
    cmd = "crankpress study" + (" --quick" if s["quick"] else "") + \
          f" --epochs {s['epochs']} --cycles {s['cycles']} -o {s['output']} --work-dir {s['work_dir']}"
    L.append(f"Command: `{cmd}`\n")
    L.append(f"* Recordings: simulated test bed, {s['cycles']} cycles per test point, encoder calibrated by the "
             "simulated coast-down, processed by `crankpress process` (calibrated, order-filtered kinematics; "
             f"pegged pressures). Work folder `{s['work_dir']}` (reused if present). Simulator seed 0 for every "
             f"test point; seeds {', '.join(map(str, seeds))} at the training point.")
    L.append(f"* Network: NARX, {s['input_delay']} input and {s['output_delay']} output delays, {s['hidden']} hidden "
             "neurons (8 in the 8-neuron row), sigmoid hidden layer, linear output, zero-mean unit-std scaling.")
    L.append(f"* RAGD: alpha_v = alpha_w = {s['alpha_rate']}, mu_v = mu_w = {s['mu']:g}, eps_switch 0.01, dead zone 0, "
             f"Jacobian clip 1e3; {s['epochs']} epochs; "
             f"schedule \"{s['schedule']}\" over blocks of {s['block_cycles']} "
             "cycles; weights, delay lines and RTRL state carried over; each epoch's time-averaged weights "
             "scored closed loop on the validation cycles; best epoch by mean |Pmax err| % + mean |theta err| deg. "
             "Teacher forced: the same trainer, rates, epochs and selection.")
    L.append(f"* Single-point protocol: training cycles 0..{s['train_cycles'] - 1} of the 1000 rpm 10 Nm recording "
             f"({s['train_cycles'] // s['block_cycles']} blocks, presented in turn), validation cycles "
             f"{s['train_cycles']}..{s['train_cycles'] + s['val_cycles'] - 1}, test cycles {s['test_from']}..end "
             f"(paper-protocol row: training cycles 0..{s['block_cycles'] - 1}, the one block presented every epoch, "
             f"validation {s['block_cycles']}..{s['block_cycles'] + s['val_cycles'] - 1}, the same test cycles). At "
             "the other test points every cycle is scored (the model never saw those recordings). The closed "
             "loop runs over the whole recording from zero state; only the scored cycles count.")
    L.append(f"* Multi-condition: training on {', '.join(f'{p[0]:g} rpm {p[1]:g} Nm' for p in s['grid_points'])}; "
             f"cycles 0..{s['grid_train_per_point'] - 1} of each (blocks of {s['block_cycles']}, interleaved "
             f"point by point and presented in turn), validation on the next {s['grid_val_per_point']} of each point "
             "(together); tested on all cycles at "
             f"{', '.join(f'{p[0]:g} rpm {p[1]:g} Nm' for p in s['grid_test_points'])} "
             f"and on cycles {s['grid_train_per_point'] + s['grid_val_per_point']}..end of the trained points. "
             + ("Velocity input scaled by the mean speed of the training cycles, (omega - mean) / mean, the other "
                "input and the target by their standard deviation. " if s.get("grid_velocity_scale", "std") == "mean"
                else "Every input scaled to zero mean, unit std. ")
             + ("RAGD learns on a prior: the lagged inverse is fitted on the same training cycles (its ridge per "
                "angle chosen on the validation cycles), the network learns the residual (its target scaled by "
                "the residual's std), the reconstruction is their sum and the epoch is chosen on that sum. "
                if s.get("grid_prior", NO_PRIOR) != NO_PRIOR else "")
             + f"Weight seeds {', '.join(map(str, _grid_seeds(s)))}, "
               f"all on simulator seed {GRID_DATA_SEED}'s recordings. The same model and protocol on every "
               f"engine of `--engines` ({', '.join(_engines(s))}); every engine has its own coast-down, encoder "
               "calibration and recordings (`engine_<name>/` in the work folder); the engines' simulator "
               "settings are in `core/study.py` (`SIM_ENGINES`) and under *The multi-condition model on every "
               "engine*.")
    runs = ", ".join("{}/{} {:.0f} s".format(r["job"]["key"], r["job"]["seed"], r["total_s"]) for r in study["results"])
    L.append(f"* Runtime: {study['total_s'] / 60:.1f} min in all ({study['recordings_s']:.0f} s preparing recordings), "
             f"{s['jobs']} worker process(es), numba single-threaded; per training run (RAGD + teacher forced + "
             f"scoring): {runs}.")
    files = study.get("processed_files", [])
    if files:
        fp = files[0].rsplit("_", 1)[-1].split(".")[0]
        L.append(f"* Processed files (`*_processed_<fingerprint>.mcap`, fingerprint {fp} = hash of the "
                 "`crankpress.process` sources and the encoder calibration, so changed processing code "
                 "gets fresh files): " + ", ".join(f"`{f}`" for f in files) + ".")
    L.append(f"* Machine: {study['machine']}.")
    L.append(f"* Raw numbers: `{Path(s['output']).with_suffix('.json').name}` beside this file.\n")
    return "\n".join(L) + "\n"


def summary_text(study: Study) -> str:
    """Short console summary: acceptance lines and the runtime."""
    lines = [f"study finished in {study['total_s'] / 60:.1f} min; wrote {study['settings']['output']}"]
    for row in acceptance(study) + map_acceptance(study):
        lines.append(f"  [{'ok' if row.met else 'NOT MET'}] {row.criterion}: {row.measured}")
    return "\n".join(lines)
