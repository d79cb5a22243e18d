"""`model.workflow.train_recordings`, the one way to train on recordings, and `EstimatorKind`.

Small simulated recordings (20 cycles at two operating points): one recording and two, the
same files as `crankpress train` writes, recordings that cannot be trained together refused
with the recording named; every registered estimator has one kind, label and CLI spelling.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from crankpress.acquire.capture import record
from crankpress.acquire.sim.config import SimConfig
from crankpress.acquire.sim.testbed import SimTestBed
from crankpress.cli import main
from crankpress.model.estimator import EstimatorKind, by_label, estimator_kinds, key_of, label_of
from crankpress.model.io import bundle_paths
from crankpress.model.workflow import (
    METHODS,
    PRIORS,
    Split,
    TrainSettings,
    parse_prior,
    prior_cli,
    save_bundle,
    train_recordings,
)
from crankpress.process.dataset import CycleSet, load_cycles

CFG = SimConfig().replace(adc={"sample_rate_hz": 20e3})
POINTS = {"a": (1000, 10), "b": (1500, 20)}
N_TRAIN, N_VAL, GAP, BLOCK = 6, 4, 1, 3
SETTINGS = TrainSettings(hidden=4, epochs=4, train_cycles=N_TRAIN, val_cycles=N_VAL, gap=GAP, block_cycles=BLOCK)
CLI_OPTS = ["--epochs", "4", "--hidden", "4", "--train-cycles", str(N_TRAIN), "--val-cycles", str(N_VAL),
            "--gap", str(GAP), "--block-cycles", str(BLOCK), "-q", "--viewer", "none"]


@pytest.fixture(scope="module")
def rec(tmp_path_factory):
    """Processed recordings ``NAME_p.mcap`` of :data:`POINTS`."""
    d = tmp_path_factory.mktemp("train_recordings")
    for i, (name, (rpm, nm)) in enumerate(POINTS.items()):
        record(SimTestBed(CFG, speed_rpm=rpm, load_nm=nm, cycles=20, seed=60 + i), d / f"{name}.mcap", progress=False)
        assert main(["process", str(d / f"{name}.mcap"), "-o", str(d / f"{name}_p.mcap"), "-q"]) == 0
    return d


def test_one_recording_is_split_sequentially(rec):
    path = rec / "a_p.mcap"
    t = train_recordings([path], SETTINGS)
    cs = load_cycles(path)
    want = Split.sequential(len(cs), N_TRAIN, N_VAL, GAP)
    assert [np.array_equal(getattr(t.split, k), getattr(want, k)) for k in ("train", "val", "test")] == [True] * 3
    assert len(t.cycles) == len(cs) and t.prior is EstimatorKind.LAGGED_INVERSE and t.names == ["a_p.mcap"]
    prov = t.bundle.provenance  # --prior auto: RAGD on the lagged inverse, and RAGD alone beside it
    assert prov["recording"] == "a_p.mcap" and prov["prior"] == "lagged_inverse" and "recordings" not in prov
    assert getattr(t.bundle.estimators[EstimatorKind.RAGD_ALONE], "prior", 1) is None
    assert prov["train_cycles"] == [int(c) for c in cs.cycles[:N_TRAIN]]
    assert prov["test_point"]["speed_rpm"] == 1000.0
    assert tuple(t.bundle.estimators) == (METHODS[0], EstimatorKind.RAGD_ALONE, *METHODS[1:])
    assert len(t.bundle.curves_of()["val_rmse_bar"]) == 4 and 1 <= t.bundle.best_epoch <= 4
    assert len(t.bundle.curves_of(EstimatorKind.RAGD_ALONE)["val_rmse_bar"]) == 4
    assert set(t.bundle.curves) >= {"ragd_best_epoch", "ragd_alone_best_epoch"}


def test_several_recordings_are_assembled_once(rec):
    paths = [rec / "a_p.mcap", rec / "b_p.mcap"]
    seen = []
    t = train_recordings(paths, SETTINGS, announce=lambda tr: seen.append(tr.bundle))
    assert seen == [None]  # announced before training
    sets = [load_cycles(p) for p in paths]
    n = [len(c) for c in sets]
    assert len(t.cycles) == sum(n) and [len(p.test) for p in t.parts] == [k - N_TRAIN - N_VAL - GAP for k in n]
    # interleaved blocks of BLOCK cycles: a's first block, then b's (offset by a's cycle count)
    assert t.split.train[:2 * BLOCK].tolist() == [*range(BLOCK), *range(n[0], n[0] + BLOCK)]
    assert len(t.split.train) == 2 * N_TRAIN and len(t.split.val) == 2 * N_VAL
    assert t.prior is EstimatorKind.LAGGED_INVERSE  # the default with several recordings
    prov = t.bundle.provenance
    assert "train_cycles" not in prov and prov["holdout_point"] is None and prov["prior"] == "lagged_inverse"
    assert [r["recording"] for r in prov["recordings"]] == ["a_p.mcap", "b_p.mcap"]
    assert [r["role"] for r in prov["recordings"]] == ["train", "train"]
    assert prov["validity"]["load_nm"] == [10.0, 20.0]
    # velocity scaled by the mean training speed (grid scaling)
    omega = t.cycles.omega_rad_s[t.split.train]
    sc = t.bundle.model.scaling
    assert sc.input_offset[1] == pytest.approx(omega.mean(), rel=1e-12)
    assert sc.input_scale[1] == pytest.approx(omega.mean(), rel=1e-12)


@pytest.mark.parametrize("files", [["a"], ["a", "b"]])
def test_the_files_are_those_crankpress_train_writes(rec, tmp_path, files):
    paths = [rec / f"{f}_p.mcap" for f in files]
    assert main(["train", *map(str, paths), "-o", str(tmp_path / "cli"), *CLI_OPTS]) == 0
    t = train_recordings(paths, SETTINGS)
    save_bundle(tmp_path / "api", t.bundle)
    cli, api = bundle_paths(tmp_path / "cli"), bundle_paths(tmp_path / "api")
    written = [(c, a) for c, a in zip(cli, api, strict=True) if c.exists()]
    assert len(written) == 6 and all(a.exists() for _, a in written)
    for c, a in written:  # the JSON names its npz by the stem
        assert c.read_bytes().replace(b'"cli.', b'"api.') == a.read_bytes(), c.name


def test_recordings_that_cannot_be_trained_together_are_refused(rec):
    a, b = load_cycles(rec / "a_p.mcap"), load_cycles(rec / "b_p.mcap")
    other = a.with_engine(dataclasses.replace(b.engine, tdc_offset_deg=3.0), "test: another engine")
    with pytest.raises(ValueError, match=r"^b_p.mcap: its engine description differs from that of a_p.mcap: "
                                         r"tdc_offset_deg 0 \(a_p.mcap: 3\); one model is "
                                         r"trained on one engine description: give the same to every recording \(train "
                                         r"--engine FILE\) if they are of one engine, else train a model per engine$"):
        train_recordings([other, b], SETTINGS, names=["a_p.mcap", "b_p.mcap"])
    # one processed with the encoder's calibration, the other without: refused (trained on a mix before)
    assert b.metadata["provenance"]["encoder_calibration"] == "none (nominal 1 deg marks)"
    cal = dataclasses.replace(a, metadata={**a.metadata, "provenance": {**a.metadata["provenance"],
                                                                        "encoder_calibration": "coast.mcap"}})
    with pytest.raises(ValueError, match=r"^a_p.mcap was processed with a crank calibration \(--encoder or "
                                         r"--tooth-calibration\), b_p.mcap without: the kinematics of b_p.mcap carry "
                                         r"the crank signal's mark errors, those of a_p.mcap not"):
        train_recordings([cal, b], SETTINGS, names=["a_p.mcap", "b_p.mcap"])
    half = CycleSet(b.cycles, b.theta_deg[:, ::2], b.omega_rad_s[:, ::2], b.alpha_rad_s2[:, ::2],
                    b.merged_bar[:, ::2], b.pressure_bar[:, ::2], b.metrics, (), dict(b.metadata), b.time_s,
                    tuple(b.cylinders))
    with pytest.raises(ValueError, match=r"^coarse: 360 samples per cycle at 2 deg.*same angle step"):
        train_recordings([a, half], SETTINGS, names=["fine", "coarse"])
    with pytest.raises(ValueError, match="a recording is given twice"):
        train_recordings([rec / "a_p.mcap", rec / "a_p.mcap"], SETTINGS)
    with pytest.raises(ValueError, match="holdout 0: needs three or more recordings"):
        train_recordings([a, b], dataclasses.replace(SETTINGS, holdout=0))
    with pytest.raises(ValueError, match=r"a_p.mcap: 20 cycles|a_p.mcap: \d+ cycles cannot hold 60 training"):
        train_recordings([rec / "a_p.mcap"], dataclasses.replace(SETTINGS, train_cycles=60))
    with pytest.raises(ValueError, match="no recording to train on"):
        train_recordings([], SETTINGS)


def test_settings_refuse_what_they_cannot_train():
    with pytest.raises(ValueError, match="inputs must be some of alpha, omega"):
        TrainSettings(inputs=("torque",))
    with pytest.raises(ValueError, match="prior must be one of none, lagged or auto"):
        TrainSettings(prior="lagged_inverse")
    with pytest.raises(ValueError, match="gap must be >= 0"):
        TrainSettings(gap=-1)
    with pytest.raises(ValueError, match="--default lagged_inverse: no such estimator; choose from auto, ragd, "):
        TrainSettings(default="lagged_inverse")  # the command line's spelling is "lagged"
    assert TrainSettings().prior_for(1) is TrainSettings().prior_for(2) is EstimatorKind.LAGGED_INVERSE
    assert TrainSettings().alone and not TrainSettings(prior=EstimatorKind.LAGGED_INVERSE).alone
    assert TrainSettings(inputs=("phase_sin",)).prior_for(1) is None  # auto: no speed or acceleration to be on
    assert TrainSettings(prior=None).prior_for(3) is None


# ---- EstimatorKind ---------------------------------------------------------------------------

def test_every_registered_estimator_has_one_kind_label_and_spelling():
    registered = estimator_kinds()
    assert {k.class_kind for k in EstimatorKind} == set(registered)
    assert all(k.estimator_class is registered[k.class_kind] and k.estimator_class.kind == k.class_kind
               for k in EstimatorKind)
    for attr in ("value", "label", "cli"):
        values = [getattr(k, attr) for k in EstimatorKind]
        assert len(set(values)) == len(values), attr
    # RAGD alone is a second RAGD network (stored as one of kind "ragd"), trained by --prior auto only
    assert set(METHODS) == set(EstimatorKind) - {EstimatorKind.RAGD_ALONE}
    assert EstimatorKind.RAGD_ALONE.estimator_class is registered["ragd"]
    # the labels are the keys of every file written so far
    assert [k.label for k in METHODS] == ["RAGD", "teacher forced", "physical inverse", "average cycle",
                                          "inverse model", "lagged inverse"]


def test_the_lagged_prior_has_one_identity():
    k = EstimatorKind.from_cli("lagged")
    assert k is EstimatorKind.LAGGED_INVERSE is EstimatorKind.from_label("lagged inverse") is EstimatorKind(
        "lagged_inverse")
    assert parse_prior("lagged") is k and prior_cli(k) == "lagged" and list(PRIORS) == [None, k]
    with pytest.raises(ValueError, match="choose from ragd, teacher_forced, physical_inverse, average_cycle, "
                                         "inverse_model, lagged"):
        EstimatorKind.from_cli("lagged inverse")
    with pytest.raises(ValueError, match="unknown estimator 'ragd'; known: RAGD, teacher forced"):
        EstimatorKind.from_label("ragd")


def test_labels_only_where_files_are_written():
    per_method = {EstimatorKind.RAGD: 1.0, "average of 2": 2.0, EstimatorKind.AVERAGE_CYCLE: 3.0}
    assert json.dumps(by_label(per_method)) == '{"RAGD": 1.0, "average of 2": 2.0, "average cycle": 3.0}'
    with pytest.raises(TypeError, match="keys must be"):  # a kind written without its label fails loudly
        json.dumps(per_method)
    assert [key_of(label_of(k)) for k in per_method] == list(per_method)
