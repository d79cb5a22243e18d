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

This module runs the study; :mod:`crankpress.cli.study_report` checks its results against
the targets and writes the report.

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
from typing import TYPE_CHECKING, Any

import numpy as np

from ..model.estimator import EstimatorKind
from ..model.evaluate import cycle_errors, summarise
from ..model.workflow import (
    METHODS,
    TrainSettings,
    cycle_theta0_deg,
    evaluate,
    input_arrays,
    parse_prior,
    train_recordings,
)
from .study_settings import StudySettings

if TYPE_CHECKING:
    from ..acquire.sim.config import SimConfig
    from ..engine_description import EngineDescription
    from ..model.workflow import Bundle, Split
    from ..process.calibration import EncoderCalibration
    from ..process.dataset import CycleSet

#: A study's results as run_study returns them and results JSON holds them (plain data).
Study = dict[str, Any]
#: (rpm, Nm, seed) of a recording of the study.
Point = tuple[float, float, int]

__all__ = ["StudySettings", "Job", "plan", "prepare_recordings", "run_job", "run_study", "job_settings"]

K = EstimatorKind
#: Keys of the methods in the study's results (plain data, as in the JSON beside the report).
LABELS = tuple(k.label for k in METHODS)
RAGD, TEACHER, PHYSICAL, AVERAGE, INVERSE, LAGGED = LABELS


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
    # a mode inside the operating range: a three-cylinder fires at 25-50 Hz between 1000 and 2000 rpm and
    # crosses the 35 Hz coupling mode near 1400 rpm, between the trained speeds, next to the unseen 1500
    "c": {
        "engine": {"bore_m": 0.077, "stroke_m": 0.086, "conrod_m": 0.140, "compression_ratio": 10.2},
        "crank_train": {"j0_kg_m2": 0.10, "reciprocating_mass_kg": 0.36},
        "coupling": {"mode_hz": 35.0, "damping_ratio": 0.06},
        "encoder": {"seed": 2207, "index_angle_deg": 0.5},
        "counters": {"jitter_ns": 20.0},
    },
    # a nonlinear driveline: the default engine on a dual-mass flywheel (soft first stage at 9 Hz, 0.4 deg
    # lash, a stop 8 times stiffer beyond 2.9 deg of twist, 2 N m friction hysteresis)
    "d": {
        "coupling": {"mode_hz": 9.0, "lash_deg": 0.4, "stop_twist_deg": 2.9, "stop_stiffness_ratio": 8.0,
                     "hysteresis_nm": 2.0},
    },
}
#: The coupling keys of a dual-mass flywheel (nonzero: a nonlinear driveline).
DMF_KEYS = ("lash_deg", "stop_twist_deg", "stop_stiffness_ratio", "hysteresis_nm")


def missing_keys(engine: str) -> list[str]:
    """The ``section.key`` settings of a study engine that this simulator does not have."""
    import dataclasses

    from ..acquire.sim.config import SimConfig

    if engine not in SIM_ENGINES:
        raise ValueError(f"unknown study engine {engine!r}; known: {', '.join(SIM_ENGINES)}")
    base = SimConfig()
    known = {sec: {f.name for f in dataclasses.fields(getattr(base, sec))} for sec in SIM_ENGINES[engine]}
    return [f"{sec}.{k}" for sec, vals in SIM_ENGINES[engine].items() for k in vals if k not in known[sec]]


def available_engines() -> tuple[str, ...]:
    """The study engines this simulator can build (every one of :data:`SIM_ENGINES` whose keys it has)."""
    return tuple(e for e in SIM_ENGINES if not missing_keys(e))


def nonlinear_driveline(sections: dict[str, Any]) -> bool:
    """Does an engine's SimConfig sections (a :data:`SIM_ENGINES` value) give it a dual-mass flywheel?"""
    return any(float(sections.get("coupling", {}).get(k, 0.0)) != 0.0 for k in DMF_KEYS)


def sim_config(engine: str) -> SimConfig:
    """The SimConfig of a study engine (:data:`SIM_ENGINES`)."""
    from ..acquire.sim.config import SimConfig

    missing = missing_keys(engine)
    if missing:
        raise ValueError(f"study engine {engine!r} needs the simulator settings {', '.join(missing)}, which this "
                         f"simulator does not have; choose from {', '.join(available_engines())}")
    return SimConfig().replace(**SIM_ENGINES[engine])


def engine_label(engine: str) -> str:
    """How the report names an engine: its name, bore x stroke and displacement."""
    g = sim_config(engine).engine.geometry()
    cc = g.displacement_m3 * 1e6
    dmf = ", dual-mass flywheel" if nonlinear_driveline(SIM_ENGINES[engine]) else ""
    return (f"engine {engine} ({g.n_cylinders} cyl, {g.bore_m * 1e3:.1f} x {g.stroke_m * 1e3:.1f} mm, "
            f"{cc:.0f} cc{dmf})")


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

    from .. import process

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

    from ..acquire.capture import record
    from ..acquire.sim.testbed import SimTestBed
    from ..engine_description import load_engine
    from ..process.tdc import find_tdc_offset
    from ..recording.info import read_info
    from ..recording.output import OutputKind, atomic_output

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
        desc = dataclasses.replace(read_info(motored).engine, origin=str(path),
                                   tdc_offset_deg=round(float(res.offset_deg), 3), name=f"study engine {engine}")
        with atomic_output(path, what=OutputKind.ENGINE) as tmp:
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
    from ..acquire.capture import record
    from ..acquire.sim.testbed import SimTestBed
    from ..process.calibration import EncoderCalibration, calibrate_recording
    from ..process.offline import process_recording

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
    from ..model.baselines import PhysicalInverse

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
    from ..model.baselines import PhysicalInverse
    from ..process.dataset import load_cycles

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
        summ, per_cycle = evaluate(bundle, ct, index)
        coverage = _band_coverage(bundle, ct, index, per_cycle[K.RAGD]) if job.key == "multi" else None
        if K.PHYSICAL_INVERSE not in summ:
            summ[K.PHYSICAL_INVERSE] = _physical_on_alpha(cs, split, ct, index)
            summ[K.PHYSICAL_INVERSE]["note"] = "on the processed acceleration"
        summ = {m.label: summ[m] for m in METHODS}
        results.append({"rpm": float(rpm), "nm": float(nm), "scope": scope, "n_cycles": int(len(index)),
                        "summaries": summ, **({"coverage_pct": coverage} if coverage else {})})
    return {"job": asdict(job), "inputs": list(ts.inputs), "hidden": ts.hidden,
            "n_train": int(len(split.train)), "n_val": int(len(split.val)),
            "best_epoch": int(best_epoch),
            "tf_best_epoch": int(bundle.curves.get(f"{K.TEACHER_FORCED.value}_best_epoch", 0)),
            "stability": _stability(bundle.curves, bundle),
            "physical_inverse": None if phys is None else
            {"inertia_kg_m2": phys.inertia_kg_m2, "eps_fraction": phys.eps_fraction},
            "scaling": bundle.model.scaling.to_dict(),
            "train_s": t_train, "total_s": time.perf_counter() - t0, "results": results}


def _band_coverage(bundle: Any, ct: CycleSet, index: np.ndarray, scored: Any) -> dict[str, float]:
    """RAGD's error bar on the scored cycles ``index`` of ``ct`` (``scored``: their CycleErrors): the % of
    cycles and cylinders whose true Pmax, angle and net IMEP lie inside the stated 2-sigma band
    (model.uncertainty)."""
    from ..model import uncertainty as U

    p = bundle.estimators[K.RAGD].predict(input_arrays(ct, bundle.inputs))
    errors = cycle_errors(p, ct.merged_bar, theta0_deg=cycle_theta0_deg(ct), step_deg=ct.step_deg,
                          firing_tdc_deg=ct.firing_tdc_deg, window_deg=ct.owner_window_deg,
                          geometry=ct.engine.corrected_geometry(), p_cyl_meas_bar=ct.pressure_bar)
    half = U.band_of(bundle, K.RAGD, ct, errors)
    if half is None:
        return {}
    shares = U.coverage(scored, {f: np.asarray(v)[index] for f, v in half.items()})
    return {f: 100.0 * v for f, v in shares.items() if v is not None}


def _worker_init() -> None:
    os.environ["NUMBA_NUM_THREADS"] = "1"
    os.environ.setdefault("OMP_NUM_THREADS", "1")


def run_study(s: StudySettings, progress: bool = True, log: Callable[[str], None] | None = print,
              overwrite: bool = True) -> Study:
    """Prepare the recordings, run every job (``s.jobs`` processes), write the report (replacing
    an existing one only with ``overwrite``)."""
    from ..progress import bar as progress_bar

    t0 = time.perf_counter()
    engines = list(dict.fromkeys(("default", *s.engines)))
    n_rec = sum(len(recording_points(s, e)) for e in engines)
    with progress_bar(n_rec, "recordings", "points", quiet=not progress) as bar:
        paths = {e: prepare_recordings(s, progress=lambda name: (bar.set_postfix_str(name), bar.update(1)), engine=e)
                 for e in engines}
    t_rec = time.perf_counter() - t0
    jobs = plan(s)
    out = []
    with progress_bar(len(jobs), "training", "models", quiet=not progress) as bar:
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
    from ..recording.output import OutputKind, atomic_outputs
    from .study_report import summary_text, write_report

    text = write_report(study)

    report, data = Path(s.output), Path(s.output).with_suffix(".json")
    with atomic_outputs([report, data], overwrite=overwrite, what=OutputKind.REPORT) as (tmp_report, tmp_data):
        tmp_report.write_text(text)
        tmp_data.write_text(json.dumps(_jsonable(study), indent=1))
    if log:
        log(summary_text(study))
    return study


def _engine_info(s: StudySettings, engine: str) -> dict[str, Any]:
    """Report data of an engine: label, simulator settings, and the TDC offset measured."""
    info = {"label": engine_label(engine), "sim_config": SIM_ENGINES[engine],
            "index_angle_deg": sim_config(engine).encoder.index_angle_deg,
            "nonlinear_driveline": nonlinear_driveline(SIM_ENGINES[engine])}
    path = engine_work_dir(s, engine) / "engine.toml"
    if path.exists():
        from ..engine_description import load_engine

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
