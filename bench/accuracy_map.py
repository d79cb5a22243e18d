"""One model across the operating map, as a user gets it, on two engines that are neither
of the study's: recordings processed and trained with `crankpress train A B C D`, scored
at an unseen point between the trained ones (the case that found the inverse model's swing).

* ``bed3``: docs/importing.md's bed 3 (999 cc three-cylinder, 71.9 x 82 mm, a lighter
  flywheel and reciprocating mass, its own encoder pattern, the index 1.35 deg after TDC,
  free-running counters that wrap, 20 ns jitter), exported as TDMS and imported with an
  engine description. Trained at 1000/1600 rpm x 10/20 Nm, unseen 1300 rpm 15 Nm.
* ``four``: a 1.8 l four-cylinder (80.5 x 88.2 mm, firing 1-3-4-2, a 21 Hz driveline mode,
  another encoder pattern, 30 ns jitter), straight from the simulator. Trained at
  1200/2200 rpm x 15/30 Nm, unseen 1700 rpm 22 Nm.

Cycles 0-29 of each trained point train, 10 validate; scored on cycles 40.. of the trained
points and on every cycle of the unseen one, for weight seeds 0, 1 and 2, RAGD on the
lagged inverse (`--prior lagged`, the default with several recordings) and the network
alone (`--prior none`), the baselines beside.

    python bench/accuracy_map.py [bed3|four ...]     # about 3 minutes per engine on 2 cores
"""

from __future__ import annotations

import contextlib
import io
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from helpers.tdms import MAP, _write_tdms  # noqa: E402

from crankpress.acquire.capture import record  # noqa: E402
from crankpress.acquire.sim.config import SimConfig  # noqa: E402
from crankpress.acquire.sim.testbed import SimTestBed  # noqa: E402
from crankpress.cli import main  # noqa: E402
from crankpress.model.estimator import EstimatorKind  # noqa: E402
from crankpress.model.workflow import evaluate, load_bundle  # noqa: E402
from crankpress.process.dataset import load_cycles  # noqa: E402
from crankpress.recording.reader import open_recording  # noqa: E402

ENGINE = {"bore_m": 0.0719, "stroke_m": 0.082, "conrod_m": 0.1375, "compression_ratio": 10.0}
INDEX_DEG = 1.35
START_TICKS = 2**32 - 2_400_000  # the counters wrap 30 ms in
CFG = SimConfig().replace(engine=ENGINE, crank_train={"j0_kg_m2": 0.085, "reciprocating_mass_kg": 0.33},
                          encoder={"index_angle_deg": INDEX_DEG, "seed": 12},
                          counters={"start_ticks": START_TICKS, "jitter_ns": 20.0}, adc={"sample_rate_hz": 20e3})
TRAINED = ((1000, 10), (1000, 20), (1600, 10), (1600, 20))
UNSEEN = (1300, 15)
FOUR = SimConfig().replace(engine={"bore_m": 0.0805, "stroke_m": 0.0882, "conrod_m": 0.1436, "compression_ratio": 10.3,
                                   "n_cylinders": 4, "firing_tdc_deg": (0.0, 540.0, 180.0, 360.0)},
                           crank_train={"j0_kg_m2": 0.14, "reciprocating_mass_kg": 0.45},
                           coupling={"mode_hz": 21.0, "damping_ratio": 0.06},
                           encoder={"seed": 77, "error_rms_deg": 0.04}, counters={"jitter_ns": 30.0},
                           adc={"channels": ("p_cyl1", "p_cyl2", "p_cyl3", "p_cyl4", "p_man")})
#: engine -> (trained points, unseen point)
CASES = {"bed3": (TRAINED, UNSEEN), "four": (((1200, 15), (1200, 30), (2200, 15), (2200, 30)), (1700, 22))}
CYCLES, N_TRAIN, N_VAL = 80, 30, 10
SEEDS = (0, 1, 2)
METHODS = (EstimatorKind.RAGD, EstimatorKind.LAGGED_INVERSE, EstimatorKind.INVERSE_MODEL, EstimatorKind.AVERAGE_CYCLE)


def _mapping(rpm, nm) -> str:
    return f"[counters]\ntrigger_ticks = {START_TICKS}\n" + MAP + f"""
[engine]
name = "bed 3: 999 cc three-cylinder"
bore_mm = 71.9
stroke_mm = 82.0
conrod_mm = 137.5
compression_ratio = 10.0
cylinders = 3
tdc_offset_deg = {INDEX_DEG}

[operating_point]
speed_rpm = {rpm}
load_nm = {nm}
"""


def _quiet(*argv) -> None:
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        rc = main([str(a) for a in argv])
    if rc != 0:
        raise SystemExit(f"crankpress {' '.join(map(str, argv))} exited {rc}")


def _recording(d: Path, engine: str, rpm, nm, seed) -> Path:
    """Simulate (bed3: export as TDMS, import with the mapping), process: the processed file."""
    stem = d / f"{engine}_{rpm}_{nm}"
    if engine == "four":
        record(SimTestBed(FOUR, speed_rpm=float(rpm), load_nm=float(nm), cycles=CYCLES, seed=seed),
               stem.with_suffix(".mcap"), progress=False)
        _quiet("process", stem.with_suffix(".mcap"), "-o", f"{stem}_p.mcap", "-q")
        return Path(f"{stem}_p.mcap")
    record(SimTestBed(CFG, speed_rpm=float(rpm), load_nm=float(nm), cycles=CYCLES, seed=seed),
           stem.with_suffix(".sim.mcap"), progress=False)
    _write_tdms(stem.with_suffix(".tdms"), open_recording(stem.with_suffix(".sim.mcap")))
    stem.with_suffix(".toml").write_text(_mapping(rpm, nm))
    _quiet("import", stem.with_suffix(".tdms"), "--map", stem.with_suffix(".toml"), "-o", stem.with_suffix(".mcap"),
           "-q")
    _quiet("process", stem.with_suffix(".mcap"), "-o", f"{stem}_p.mcap", "-q")
    return Path(f"{stem}_p.mcap")


def _train(d: Path, files, prior: str, seed: int) -> Path:
    """`crankpress train` in its own process (two run at once)."""
    out = d / f"m_{Path(files[0]).name.split('_')[0]}_{prior}_{seed}"
    argv = ["train", *files, "-o", out, "--prior", prior, "--seed", seed, "--train-cycles", N_TRAIN,
            "--val-cycles", N_VAL, "--gap", 0, "-q"]
    done = subprocess.run([sys.executable, "-m", "crankpress", *map(str, argv)], capture_output=True, text=True)
    if done.returncode != 0:
        raise SystemExit(f"crankpress train exited {done.returncode}:\n{done.stderr[-2000:]}")
    return out.with_suffix(".json")


def _figures(summary) -> tuple:
    return (summary["pmax_err_pct"]["mean_abs"], summary["theta_err_deg"]["mean_abs"],
            summary["imep_err_pct"]["mean_abs"])


def run(engine: str) -> None:
    t0 = time.perf_counter()
    trained_points, unseen_point = CASES[engine]
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        points = [*trained_points, unseen_point]
        files = {p: _recording(d, engine, *p, seed=30 + i) for i, p in enumerate(points)}
        sets = {p: load_cycles(f) for p, f in files.items()}
        print(f"## {engine}: {len(points)} points x {CYCLES} cycles recorded and processed "
              f"({time.perf_counter() - t0:.0f} s)")
        jobs = [(prior, seed) for prior in ("lagged", "none") for seed in SEEDS]
        with ThreadPoolExecutor(2) as ex:  # each training is its own process
            models = dict(zip(jobs, ex.map(lambda j: _train(d, [files[p] for p in trained_points], *j), jobs),
                              strict=True))
        print(f"trained {len(jobs)} models ({time.perf_counter() - t0:.0f} s)\n")
        print("mean |Pmax err| % / mean |angle err| deg / mean |net IMEP err| %; trained points: the range over "
              "the four\n")
        un = f"unseen {unseen_point[0]}/{unseen_point[1]}"
        print(f"| prior | seed | method | {un} | trained points |\n|---|---|---|---|---|")
        for (prior, seed), path in models.items():
            bundle = load_bundle(path)
            unseen, _ = evaluate(bundle, sets[unseen_point])
            trained = [evaluate(bundle, sets[p], np.arange(N_TRAIN + N_VAL, len(sets[p])))[0] for p in trained_points]
            methods = METHODS if (prior, seed) == ("lagged", SEEDS[0]) else (EstimatorKind.RAGD,)
            for m in methods:
                u = _figures(unseen[m])
                t = np.array([_figures(s[m]) for s in trained])
                lo, hi = t.min(axis=0), t.max(axis=0)
                label = m.label if m is EstimatorKind.RAGD else f"{m.label} (baseline)"
                print(f"| {prior} | {seed} | {label} | {u[0]:.2f} / {u[1]:.2f} / {u[2]:.1f} | "
                      f"{lo[0]:.2f}-{hi[0]:.2f} / {lo[1]:.2f}-{hi[1]:.2f} / {lo[2]:.1f}-{hi[2]:.1f} |")
    print(f"\n{time.perf_counter() - t0:.0f} s\n")


def main_(argv=None) -> None:
    for engine in (argv or list(CASES)):
        if engine not in CASES:
            raise SystemExit(f"unknown engine {engine!r}; choose from {', '.join(CASES)}")
        run(engine)


if __name__ == "__main__":
    main_(sys.argv[1:])
