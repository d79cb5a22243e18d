"""Training on several recordings (operating points) and the model's validity range, through the CLI.

Small simulated recordings of an engine other than the simulator's default (geometry, inertia,
index angle, counter jitter), a few cycles each: the split per recording, the interleaved
training blocks and the held-out point, the trained speed and load range against the
simulator's set points, the per-point and pooled tables against independent NumPy sums, the
warning and the per-cycle flags outside the range; the same through TDMS exports imported
with a mapping that carries the engine description.
"""

from __future__ import annotations

import json
import re

import numpy as np
import pytest
from helpers.tdms import MAP, _write_tdms

from crankpress.acquire.capture import record
from crankpress.acquire.sim.config import SimConfig
from crankpress.acquire.sim.testbed import SimTestBed
from crankpress.cli import main
from crankpress.conventions import speed_over_angle_rpm
from crankpress.model.estimator import EstimatorKind
from crankpress.model.multi import SPEED_MARGIN, multi_split
from crankpress.model.narx import NarxConfig, predict_closed_loop
from crankpress.model.ragd import RagdConfig
from crankpress.model.workflow import Split, cycle_theta0_deg, evaluate, input_arrays, load_bundle, train_bundle
from crankpress.process.dataset import load_cycles
from crankpress.recording.reader import open_recording

ENGINE = {"bore_m": 0.0719, "stroke_m": 0.082, "conrod_m": 0.1375, "compression_ratio": 10.5}
INDEX_DEG = 0.8
CFG = SimConfig().replace(engine=ENGINE, crank_train={"j0_kg_m2": 0.09}, encoder={"index_angle_deg": INDEX_DEG},
                          counters={"jitter_ns": 20.0}, adc={"sample_rate_hz": 20e3})
#: name -> (rpm, Nm); t*: trained, h: held out, inside: unseen inside the range, fast/heavy: outside it
#: (fast 13 % above the trained speeds: far beyond them a model of 6 training cycles a point reconstructs
#: no possible pressure, and predict refuses to write it).
POINTS = {"t0": (1000, 10), "t1": (1000, 20), "t2": (1500, 10), "t3": (1500, 20), "h": (1250, 15),
          "inside": (1200, 14), "fast": (1700, 15), "heavy": (1250, 40)}
N_TRAIN, N_VAL, GAP, BLOCK = 6, 4, 1, 3
TRAIN_OPTS = ["--epochs", "6", "--hidden", "4", "--train-cycles", str(N_TRAIN), "--val-cycles", str(N_VAL),
              "--gap", str(GAP), "--block-cycles", str(BLOCK), "-q"]
TRAINED = ("t0", "t1", "t2", "t3")


@pytest.fixture(scope="module")
def points(tmp_path_factory):
    """Raw and processed recordings of every point; folder ``d``: ``NAME.mcap``, ``NAME_p.mcap``."""
    d = tmp_path_factory.mktemp("multi")
    for i, (name, (rpm, nm)) in enumerate(POINTS.items()):
        record(SimTestBed(CFG, speed_rpm=rpm, load_nm=nm, cycles=20, seed=40 + i), d / f"{name}.mcap", progress=False)
        assert main(["process", str(d / f"{name}.mcap"), "-o", str(d / f"{name}_p.mcap"), "-q"]) == 0
    return d


@pytest.fixture(scope="module")
def model(points):
    """Trained on t0..t3 (a quoted glob) with h held out."""
    d = points
    assert main(["train", str(d / "t?_p.mcap"), str(d / "h_p.mcap"), "--holdout-point", str(d / "h_p.mcap"),
                 "-o", str(d / "m"), *TRAIN_OPTS]) == 0
    return d / "m.json"


def _table_row(text: str, header: str, method=EstimatorKind.RAGD) -> list:
    """Numbers of ``method``'s row in the table printed after the line starting ``header``, after
    its validation column (the row marked ``*`` or not)."""
    lines = text.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith(header))
    row = next(line for line in lines[start + 1:] if line.lstrip("* ").startswith(method.label))
    return [float("nan") if v == "-" else float(v) for v in row.lstrip("* ")[len(method.label):].split()[1:]]


@pytest.mark.slow
def test_split_per_recording_interleaved_blocks_and_holdout(points, model):
    d = points
    sets = [load_cycles(d / f"{n}_p.mcap") for n in (*TRAINED, "h")]
    prov = json.loads(model.read_text())["provenance"]
    recs = prov["recordings"]
    assert [r["recording"] for r in recs] == [f"{n}_p.mcap" for n in (*TRAINED, "h")]  # the glob, sorted
    assert [r["role"] for r in recs] == ["train"] * 4 + ["holdout"] and prov["holdout_point"] == "h_p.mcap"
    for r, cs in zip(recs, sets, strict=True):
        n_train = 0 if r["role"] == "holdout" else N_TRAIN
        assert r["train_cycles"] == cs.cycles[:n_train].tolist()
        assert r["val_cycles"] == cs.cycles[n_train:n_train + N_VAL].tolist()
        assert r["test_cycles"] == cs.cycles[n_train + N_VAL + GAP:].tolist()
        assert r["test_point"]["speed_rpm"] == POINTS[r["recording"][:-7]][0]
    ms = multi_split(sets, n_train=N_TRAIN, n_val=N_VAL, gap=GAP, block_cycles=BLOCK, holdout=4)
    off = np.cumsum([0] + [len(c) for c in sets])
    blocks = [off[p] + np.arange(b * BLOCK, (b + 1) * BLOCK) for b in range(N_TRAIN // BLOCK) for p in range(4)]
    assert np.array_equal(ms.split.train, np.concatenate(blocks))  # A1 B1 C1 D1 A2 B2 C2 D2
    assert np.array_equal(ms.split.val[-N_VAL:], off[4] + np.arange(N_VAL))  # the held-out point validates
    assert len(ms.split.val) == 5 * N_VAL

    # the CLI trained exactly this split, with the velocity scaled by the mean training speed
    bundle = load_bundle(model)
    sc = bundle.model.scaling
    omega_train = ms.cycles.omega_rad_s[ms.split.train]
    assert sc.input_offset[1] == pytest.approx(omega_train.mean(), rel=1e-12)
    assert sc.input_scale[1] == pytest.approx(omega_train.mean(), rel=1e-12)
    narx = NarxConfig(n_inputs=2, n_hidden=4, input_names=("alpha_rad_s2", "omega_rad_s"))
    ragd = RagdConfig(n_epochs=6, cycles_per_epoch=BLOCK, theta0_deg=cycle_theta0_deg(ms.cycles))
    again = train_bundle(ms.cycles, ("alpha", "omega"), ms.split, narx=narx, ragd=ragd, baselines=False,
                         scaling=sc, prior=EstimatorKind.LAGGED_INVERSE)
    assert np.array_equal(again.model.W, bundle.model.W) and np.array_equal(again.model.V, bundle.model.V)
    # several recordings: RAGD learns on the lagged inverse (--prior auto), stored in the main file
    doc = json.loads(model.read_text())
    assert doc["format"] == "crankpress.narx/2" and doc["prior"]["kind"] == "lagged_inverse"
    assert prov["prior"] == "lagged_inverse"
    prior = bundle.estimators[EstimatorKind.RAGD].prior
    assert np.array_equal(prior.coef, again.estimators[EstimatorKind.RAGD].prior.coef)
    u = input_arrays(ms.cycles, ("alpha", "omega"))[ms.split.val]
    assert np.array_equal(bundle.estimators[EstimatorKind.RAGD].predict(u),
                          prior.predict(u) + predict_closed_loop(bundle.model, u))


def test_validity_range_is_the_trained_speeds_loads_and_engine(points, model):
    v = json.loads(model.read_text())["provenance"]["validity"]
    rpm = [speed_over_angle_rpm(load_cycles(points / f"{n}_p.mcap").omega_rad_s[:N_TRAIN]) for n in TRAINED]
    assert v["speed_rpm"] == [pytest.approx(np.min(rpm), rel=1e-12), pytest.approx(np.max(rpm), rel=1e-12)]
    assert v["speed_rpm"][0] == pytest.approx(1000, rel=0.01) and v["speed_rpm"][1] == pytest.approx(1500, rel=0.01)
    assert v["load_nm"] == [10.0, 20.0]  # the held-out 15 Nm point is not part of it
    assert v["engine"]["bore_m"] == ENGINE["bore_m"] and v["engine"]["conrod_m"] == ENGINE["conrod_m"]


def test_model_info_names_the_held_out_point_apart(model, capsys):
    """model-info said "trained on t0_p.mcap, ..., h_p.mcap", the held-out point among the trained ones."""
    assert main(["model-info", "--model", str(model)]) == 0
    first = " ".join(capsys.readouterr().out.split("\n  trained at ")[0].split())
    trained = ", ".join(f"{n}_p.mcap" for n in TRAINED)
    assert first == f"{model}: trained on {trained}; held out (validation only): h_p.mcap"


def test_evaluate_prints_a_table_per_point_and_the_pooled_one(points, model, capsys):
    d = points
    capsys.readouterr()
    assert main(["evaluate", "--model", str(model), str(d / "inside_p.mcap"), str(d / "t1_p.mcap")]) == 0
    cap = capsys.readouterr()
    assert "warning" not in cap.err
    bundle = load_bundle(model)
    inside, t1 = load_cycles(d / "inside_p.mcap"), load_cycles(d / "t1_p.mcap")
    n_unseen = len(t1) - N_TRAIN - N_VAL
    assert f"m.json on inside_p.mcap (1200 rpm, 14 Nm): all {len(inside)} cycles" in cap.out
    assert f"m.json on t1_p.mcap (1000 rpm, 20 Nm): {n_unseen} unseen cycles" in cap.out
    assert f"pooled over 2 recordings: {len(inside) + n_unseen} cycles" in cap.out
    s_in, e_in = evaluate(bundle, inside)
    s_t1, e_t1 = evaluate(bundle, t1, np.arange(N_TRAIN + N_VAL, len(t1)))  # unseen: after train + val
    for head, s in (("m.json on inside", s_in), ("m.json on t1", s_t1)):
        row = _table_row(cap.out, head)
        assert row[0] == pytest.approx(s[EstimatorKind.RAGD]["pmax_err_pct"]["mean_abs"], abs=0.006)
        assert row[3] == pytest.approx(s[EstimatorKind.RAGD]["theta_err_deg"]["mean_abs"], abs=0.006)
    for method in (EstimatorKind.RAGD, EstimatorKind.AVERAGE_CYCLE):
        err = np.concatenate([e_in[method].pmax_err_pct.ravel(), e_t1[method].pmax_err_pct.ravel()])
        theta = np.concatenate([e_in[method].theta_err_deg.ravel(), e_t1[method].theta_err_deg.ravel()])
        row = _table_row(cap.out, "pooled", method)
        assert row[0] == pytest.approx(np.nanmean(np.abs(err)), abs=0.006)
        assert row[1] == pytest.approx(np.nanmean(err), abs=0.006)
        assert row[4] == pytest.approx(np.nanmean(theta), abs=0.006)


def test_outside_the_trained_speed_range_warns_and_flags_every_cycle(points, model, capsys):
    d = points
    capsys.readouterr()
    assert main(["predict", "--model", str(model), str(d / "fast_p.mcap"), str(d / "inside_p.mcap"),
                 "-o", str(d / "pred")]) == 0
    err = " ".join(capsys.readouterr().err.split())  # warnings wrap
    assert "warning: fast_p.mcap" in err and "outside the trained speed range" in err
    # the point inside the range gets no range warning (its band may still warn: 6 training cycles a point)
    assert not any("inside_p.mcap" in w and "outside the trained" in w for w in err.split("warning: "))
    fast = load_cycles(d / "fast_p.mcap")
    rec = open_recording(d / "pred" / "fast_p_pred.mcap")
    flags = [m for m in rec.blocks("/events") if m.kind == "outside_validity"]
    assert [int(m.extra["cycle"]) for m in flags] == fast.cycles.tolist()
    rpm = speed_over_angle_rpm(fast.omega_rad_s)
    assert [float(m.extra["speed_rpm"]) for m in flags] == pytest.approx(rpm, abs=0.051)
    assert rpm.min() > 1500 * (1 + SPEED_MARGIN)  # the simulator ran it at 2100 rpm
    assert rec.metadata["prediction"]["outside_validity_cycles"] == len(fast)
    assert len(rec.blocks("/model/merged")) == len(fast)
    inside = open_recording(d / "pred" / "inside_p_pred.mcap")
    assert inside.blocks("/events") == [] and inside.metadata["prediction"]["outside_validity_cycles"] == 0

    # evaluate and view warn too; a load outside the trained loads flags the recording
    assert main(["evaluate", "--model", str(model), str(d / "fast_p.mcap")]) == 0
    n = len(fast)
    err = " ".join(capsys.readouterr().err.split())  # warnings wrap
    assert re.search(rf"{n} of {n} cycles .* outside the trained speed range (99\d|10\d\d)-15\d\d rpm", err)
    assert main(["view", str(d / "fast_p.mcap"), "--model", str(model), "-o", str(d / "fast.rrd")]) == 0
    assert "warning: fast_p.mcap" in capsys.readouterr().err
    # at twice the trained load this small network's reconstruction is no pressure on any cycle
    # (-66..53 bar): predict warns why and refuses to write a file of impossible figures
    assert main(["predict", "--model", str(model), str(d / "heavy_p.mcap"), "-o", str(d / "heavy_pred.mcap")]) == 2
    err = capsys.readouterr().err
    assert "load 40 Nm lies outside the trained load range 10-20 Nm" in err
    assert "is no possible pressure" in err and not (d / "heavy_pred.mcap").exists()


def test_one_recording_is_todays_protocol_and_old_models_still_load(points, capsys):
    d = points
    stem = d / "single"
    assert main(["train", str(d / "t2_p.mcap"), "-o", str(stem), *TRAIN_OPTS, "--prior", "none"]) == 0
    cs = load_cycles(d / "t2_p.mcap")
    narx = NarxConfig(n_inputs=2, n_hidden=4, input_names=("alpha_rad_s2", "omega_rad_s"))
    ragd = RagdConfig(n_epochs=6, cycles_per_epoch=BLOCK, theta0_deg=cycle_theta0_deg(cs))
    ref = train_bundle(cs, ("alpha", "omega"), Split.sequential(len(cs), N_TRAIN, N_VAL, GAP), narx=narx, ragd=ragd)
    got = load_bundle(stem.with_suffix(".json"))
    for name in (EstimatorKind.RAGD, EstimatorKind.TEACHER_FORCED):
        m1, m2 = ref.estimators[name].model, got.estimators[name].model
        assert np.array_equal(m1.W, m2.W) and np.array_equal(m1.V, m2.V)
        assert m1.scaling.to_dict() == m2.scaling.to_dict()  # unit-std scaling, as before
    doc = json.loads(stem.with_suffix(".json").read_text())
    assert doc["provenance"]["train_cycles"] == cs.cycles[:N_TRAIN].tolist() and "recordings" not in doc["provenance"]
    assert doc["provenance"]["validity"]["load_nm"] == [10.0, 10.0]
    assert doc["format"] == "crankpress.narx/1" and "prior" not in doc  # --prior none: the network alone

    # a model written before the validity range: loads, predicts, flags nothing
    del doc["provenance"]["validity"]
    stem.with_suffix(".json").write_text(json.dumps(doc))
    capsys.readouterr()
    assert main(["predict", "--model", str(stem.with_suffix(".json")), str(d / "fast_p.mcap"),
                 "-o", str(d / "old.mcap")]) == 0
    err = capsys.readouterr().err  # the tiny model's error bar is wide: that warning only
    assert [w for w in err.split("warning: ")[1:] if "2-sigma band of Pmax" not in w] == []
    assert open_recording(d / "old.mcap").blocks("/events") == []


def test_bad_multi_arguments_are_named(points, capsys):
    d = points
    assert main(["train", str(d / "nothing*_p.mcap"), "-o", str(d / "x"), "-q"]) == 2
    assert "nothing*_p.mcap: no file matches this pattern; check it (expected a processed .mcap recording)" in \
        capsys.readouterr().err
    assert main(["train", str(d / "t0_p.mcap"), str(d / "t1_p.mcap"), "--holdout-point", str(d / "t1_p.mcap"),
                 "-o", str(d / "x"), "-q"]) == 2
    assert "--holdout-point" in capsys.readouterr().err
    assert main(["train", str(d / "t0_p.mcap"), str(d / "t1_p.mcap"), str(d / "t2_p.mcap"),
                 "--holdout-point", str(d / "h_p.mcap"), "-o", str(d / "x"), "-q"]) == 2
    assert "not one of the recordings given" in capsys.readouterr().err
    assert main(["train", str(d / "t0_p.mcap"), str(d / "t0_p.mcap"), "-o", str(d / "x"), "-q"]) == 2
    assert "given twice" in capsys.readouterr().err
    (d / "pred_file").write_text("x")
    assert main(["predict", "--model", str(d / "m.json"), str(d / "t0_p.mcap"), str(d / "t1_p.mcap"),
                 "-o", str(d / "pred_file")]) == 2
    assert "-o must be a folder" in capsys.readouterr().err


# ---- imported (non-simulator) recordings: TDMS + a mapping with the engine description -------------
def _mapping(rpm, nm) -> str:
    return MAP + f"""
[engine]
name = "test bed: 0.99 l three-cylinder"
bore_mm = {ENGINE["bore_m"] * 1e3:g}
stroke_mm = {ENGINE["stroke_m"] * 1e3:g}
conrod_mm = {ENGINE["conrod_m"] * 1e3:g}
compression_ratio = {ENGINE["compression_ratio"]:g}
cylinders = 3
tdc_offset_deg = {INDEX_DEG:g}

[operating_point]
speed_rpm = {rpm:g}
load_nm = {nm:g}
"""


@pytest.mark.slow
def test_train_and_evaluate_imported_tdms_recordings_with_an_engine(points, tmp_path, capsys):
    names = (*TRAINED, "inside")
    for n in names:
        _write_tdms(tmp_path / f"{n}.tdms", open_recording(points / f"{n}.mcap"))
        (tmp_path / f"{n}.toml").write_text(_mapping(*POINTS[n]))
        assert main(["import", str(tmp_path / f"{n}.tdms"), "--map", str(tmp_path / f"{n}.toml"),
                     "-o", str(tmp_path / f"{n}.mcap"), "-q"]) == 0
        assert main(["process", str(tmp_path / f"{n}.mcap"), "-o", str(tmp_path / f"{n}_p.mcap"), "-q"]) == 0
    capsys.readouterr()
    files = [str(tmp_path / f"{n}_p.mcap") for n in TRAINED]
    assert main(["train", *files, "-o", str(tmp_path / "m"), *TRAIN_OPTS]) == 0
    assert main(["evaluate", "--model", str(tmp_path / "m.json"), str(tmp_path / "inside_p.mcap")]) == 0
    cap = capsys.readouterr()
    assert "no engine description" not in cap.err and "warning" not in cap.err
    cs = load_cycles(tmp_path / "inside_p.mcap")
    assert cs.metadata["test_point"]["speed_rpm"] == 1200.0
    assert cs.engine.geometry.bore_m == pytest.approx(ENGINE["bore_m"], rel=1e-12)
    assert f"m.json on inside_p.mcap (1200 rpm, 14 Nm): all {len(cs)} cycles" in cap.out
    bundle = load_bundle(tmp_path / "m.json")
    s, _ = evaluate(bundle, cs)
    want = s[EstimatorKind.RAGD]["pmax_err_pct"]["mean_abs"]
    assert _table_row(cap.out, "m.json on inside")[0] == pytest.approx(want, abs=0.006)
    v = bundle.provenance["validity"]
    assert v["engine"]["tdc_offset_deg"] == INDEX_DEG
    assert v["engine"]["bore_m"] == pytest.approx(ENGINE["bore_m"], rel=1e-12)
    assert v["load_nm"] == [10.0, 20.0]
    assert v["speed_rpm"][0] == pytest.approx(1000, rel=0.01) and v["speed_rpm"][1] == pytest.approx(1500, rel=0.01)

    # without an [operating_point] table the table is headed by the measured speed
    (tmp_path / "bare.toml").write_text(_mapping(1200, 14).split("[operating_point]")[0])
    assert main(["import", str(tmp_path / "inside.tdms"), "--map", str(tmp_path / "bare.toml"),
                 "-o", str(tmp_path / "bare.mcap"), "-q"]) == 0
    assert main(["process", str(tmp_path / "bare.mcap"), "-o", str(tmp_path / "bare_p.mcap"), "-q"]) == 0
    capsys.readouterr()
    assert main(["evaluate", "--model", str(tmp_path / "m.json"), str(tmp_path / "bare_p.mcap")]) == 0
    rpm = float(speed_over_angle_rpm(load_cycles(tmp_path / "bare_p.mcap").omega_rad_s.ravel()))
    assert abs(rpm - 1200) < 12
    assert f"m.json on bare_p.mcap ({rpm:.0f} rpm measured, ? Nm)" in capsys.readouterr().out


@pytest.mark.parametrize("damage", [{"speed_rpm_x": [1000.0, 1500.0]}, {"speed_rpm": [1500.0, "1000"]},
                                    {"speed_rpm": [1000.0, 1500.0], "load_nm": [20.0]}, [1000.0, 1500.0]])
def test_a_damaged_validity_range_is_a_named_error(points, model, tmp_path, capsys, damage):
    """Found by `make fuzz`: a model whose provenance 'validity' lost its speed_rpm crashed predict."""
    import shutil

    for f in model.parent.glob("m.*"):
        shutil.copy(f, tmp_path / f.name)
    doc = json.loads((tmp_path / "m.json").read_text())
    where = doc if "provenance" in doc else doc.setdefault("info", {})
    prov = where.get("provenance") if isinstance(where.get("provenance"), dict) else None
    assert prov is not None and "validity" in prov, list(doc)
    prov["validity"] = damage
    (tmp_path / "m.json").write_text(json.dumps(doc))
    d = points
    capsys.readouterr()
    for argv in (["predict", "--model", str(tmp_path / "m.json"), str(d / "fast_p.mcap"),
                  "-o", str(tmp_path / "p.mcap")],
                 ["evaluate", "--model", str(tmp_path / "m.json"), str(d / "fast_p.mcap")]):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert "provenance 'validity' is not what `crankpress train` writes" in err and "Traceback" not in err
    assert not (tmp_path / "p.mcap").exists()
