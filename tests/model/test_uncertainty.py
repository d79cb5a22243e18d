"""`model.uncertainty`: the error bar of a reconstructed cycle, calibrated on the validation cycles.

The rules on numbers (small-sample inflation, the RMS with its bias, the map term, the band's
units, coverage), then end to end on study engine "b" (not the simulator's default): train on
one recording, and the stated 2-sigma band covers 90-99 % of the unseen cycles' true Pmax, angle
and net IMEP; `predict` writes the band, says where it comes from and warns past the limit.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.special import polygamma
from scipy.stats import chi2, norm
from scipy.stats import t as t_dist

from crankpress.model import uncertainty as U
from crankpress.model.estimator import EstimatorKind
from crankpress.model.evaluate import CycleErrors


def errors(pmax_meas, pmax_pred, theta_err=0.0, imep_meas=None, imep_pred=None):
    pm, pp = np.asarray(pmax_meas, float), np.asarray(pmax_pred, float)
    return CycleErrors(pm, pp, np.zeros(pm.shape), np.zeros(pm.shape) + theta_err, np.zeros(pm.shape),
                       None if imep_meas is None else np.asarray(imep_meas, float),
                       None if imep_pred is None else np.asarray(imep_pred, float))


def test_the_inflation_is_the_chi_square_upper_bound():
    # P(sigma_hat^2 n / sigma^2 < chi2.ppf(0.1, n)) = 0.1: sigma <= rms * inflation with 90 % confidence
    for n in (3, 40, 400):
        assert U.inflation(n) == pytest.approx(np.sqrt(n / chi2.ppf(0.10, n)), rel=1e-12)
    assert U.inflation(10) > U.inflation(40) > U.inflation(400) > 1.0
    with pytest.raises(ValueError, match="at least one error"):
        U.inflation(0)


def test_the_inflated_rms_covers_the_true_sigma_as_often_as_stated():
    rng = np.random.default_rng(5)
    trials = rng.normal(0.0, 1.0, (4000, 12))
    covered = np.mean([U.calibrated_sigma(t[:, None])[0] >= 1.0 for t in trials])
    assert 0.88 < covered < 0.92  # CONFIDENCE 0.90
    bare = np.mean(np.sqrt(np.mean(trials ** 2, axis=1)) >= 1.0)
    assert bare < 0.55  # the bare RMS of 12 cycles is below sigma about half the time


def test_the_sigma_is_the_rms_with_the_bias_counted_per_cycle():
    e = np.array([[1.0, 3.0], [1.0, 3.0], [np.nan, np.nan], [1.0, np.nan]])
    sigma, n = U.calibrated_sigma(e)
    assert n == 3  # cycles with a finite error; the row of NaN is left out
    assert sigma == pytest.approx(np.sqrt(np.mean(np.array([1, 3, 1, 3, 1.0]) ** 2)) * U.inflation(3))
    assert U.calibrated_sigma(np.full((4, 2), np.nan)) == (None, 0)


def test_the_prediction_sigma_holds_95_percent_of_a_new_error():
    # normal errors, 10 cycles a calibration: the stated 2-sigma band holds 95 % of the next error of a
    # biased model, a little more without a bias (the band about zero takes in the mean's own noise)
    rng = np.random.default_rng(11)
    for bias, lo, hi in ((0.0, 0.955, 0.98), (3.0, 0.94, 0.96)):
        trials = rng.normal(bias, 1.0, (3000, 11))
        sig = np.array([U.prediction_sigma(t[:10, None])[0] for t in trials])
        held = np.mean(np.abs(trials[:, 10]) <= 2.0 * sig)
        assert lo < held < hi, (bias, held)
        bare = np.mean(np.abs(trials[:, 10]) <= 2.0 * np.sqrt(np.mean(trials[:, :10] ** 2, axis=1)))
        assert bare < 0.94 if bias == 0.0 else bare > 0.99  # twice the bare RMS: too few, or far too many
    # closed form: no spread, the band is the bias; no bias, the t prediction interval
    assert U.prediction_sigma(np.full((5, 1), -0.8)) == (pytest.approx(0.4), 5)
    e = np.array([[1.0], [-1.0]] * 20)
    sd = np.std(e, ddof=1) * np.sqrt(1 + 1 / 40) * t_dist.ppf(0.975, 39)
    assert U.prediction_sigma(e)[0] == pytest.approx(sd / 2.0, rel=1e-9)
    assert U.prediction_sigma(np.full((3, 2), np.nan)) == (None, 0)
    assert U.prediction_sigma(np.array([[2.0]])) == U.calibrated_sigma(np.array([[2.0]]))  # one cycle


def test_calibrate_writes_the_plain_document_per_method_and_point():
    good = errors([[20.0], [20.0]], [[20.2], [19.8]], theta_err=0.5, imep_meas=[[2.0], [2.0]],
                  imep_pred=[[2.02], [2.02]])
    wide = errors([[20.0], [20.0]], [[20.6], [19.4]], theta_err=0.5, imep_meas=[[2.0], [2.0]],
                  imep_pred=[[2.02], [2.02]])
    doc = U.calibrate({EstimatorKind.RAGD: [good, wide], "extra": [good, good]}, [(1000.0, 10.0), (2000.0, 20.0)])
    assert json.loads(json.dumps(doc)) == doc and doc["format"] == 2
    assert doc["speed_scale_rpm"] == 1000.0 and doc["load_scale_nm"] == 10.0
    ragd = doc["methods"]["RAGD"]
    assert ragd["cycles"] == 4 and ragd["theta_deg"] == pytest.approx(0.25)  # a constant error: the band is it
    assert ragd["imep_pct"] == pytest.approx(0.5)
    pooled = U.prediction_sigma(np.array([[1.0], [-1.0], [3.0], [-3.0]]))[0]
    assert ragd["pmax_pct"] == pytest.approx(pooled)
    one, three = (U.prediction_sigma(np.array([[v], [-v]]))[0] for v in (1.0, 3.0))  # two points: not shrunk
    assert [r["pmax_pct"] for r in ragd["points"]] == [pytest.approx(one), pytest.approx(three)]
    assert ragd["points"][1] == {"speed_rpm": 2000.0, "load_nm": 20.0, "cycles": 2, "pmax_pct": pytest.approx(three),
                                 "theta_deg": pytest.approx(0.25), "imep_pct": pytest.approx(0.5)}
    sig = U.sigma_of({"uncertainty": doc}, "RAGD")
    assert sig["points"][0]["pmax_pct"] == ragd["points"][0]["pmax_pct"] and sig["speed_scale_rpm"] == 1000.0
    single = U.calibrate({EstimatorKind.RAGD: good})  # one recording: the pooled sigmas only
    assert "points" not in single["methods"]["RAGD"] and "speed_scale_rpm" not in single
    assert U.sigma_of({}, "RAGD") is None and U.sigma_of({"uncertainty": doc}, "no such") is None
    with pytest.raises(ValueError, match=r"provenance\.uncertainty must be .*train the model again"):
        U.sigma_of({"uncertainty": {"format": 3, "methods": {}}}, "RAGD")
    with pytest.raises(ValueError, match=r"methods\['RAGD'\]\.pmax_pct must be a finite number"):
        U.sigma_of({"uncertainty": {"format": 1, "methods": {"RAGD": {**ragd, "pmax_pct": -1}}}}, "RAGD")
    bad = json.loads(json.dumps(doc))
    bad["methods"]["RAGD"]["points"][1]["speed_rpm"] = "fast"
    with pytest.raises(ValueError, match=r"methods\['RAGD'\]\.points\[1\]\.speed_rpm must be a finite number"):
        U.sigma_of({"uncertainty": bad}, "RAGD")


def test_per_point_sigmas_shrink_by_what_chance_explains_of_their_spread():
    # 10 cycles a point: ln s^2 varies by trigamma(5) = 0.2213 by chance alone
    noise = float(polygamma(1, 5.0))
    same = U.shrunk([1.0, 1.1, 0.9], [10, 10, 10])  # a spread chance explains: all the geometric mean
    np.testing.assert_allclose(same, np.exp(np.mean(np.log([1.0, 1.1, 0.9]))))
    logs = np.log(np.array([1.0, 3.0, 9.0]) ** 2)
    keep = 1.0 - noise / np.var(logs, ddof=1)
    far = U.shrunk([1.0, 3.0, 9.0], [10, 10, 10])  # points that differ keep most of it
    np.testing.assert_allclose(np.log(np.square(far)), logs.mean() + keep * (logs - logs.mean()))
    assert far[0] > 1.0 and far[2] < 9.0 and far[2] / far[0] > 8.0
    assert U.shrunk([2.0, None, 0.0, 3.0], [10] * 4) == [2.0, None, 0.0, 3.0]  # two known sigmas: as they were


def test_the_cycle_term_is_each_points_own_and_interpolated_between_them():
    cal = {"pmax_pct": 9.0, "theta_deg": 0.3, "imep_pct": None, "cycles": 30, "speed_scale_rpm": 1000.0,
           "load_scale_nm": 10.0,
           "points": [{"speed_rpm": 1000.0, "load_nm": 10.0, "pmax_pct": 1.0, "theta_deg": 0.1, "imep_pct": None},
                      {"speed_rpm": 2000.0, "load_nm": 10.0, "pmax_pct": 3.0, "theta_deg": None, "imep_pct": None},
                      {"speed_rpm": 2000.0, "load_nm": 20.0, "pmax_pct": 2.0, "theta_deg": 0.2, "imep_pct": None}]}
    s = U.point_sigma(cal, np.array([1000.0, 2000.0, 1500.0]), 10.0)
    # at a trained point its own; half-way between the two at 10 Nm: w = 4, 4 and 1 / (0.25 + 1) = 0.8
    mid = np.sqrt((4 * 1.0 + 4 * 9.0 + 0.8 * 4.0) / 8.8)
    np.testing.assert_allclose(s["pmax_pct"], [1.0, 3.0, mid])
    # a point without that figure is left out: at 2000/10 the angle comes from the other two
    np.testing.assert_allclose(s["theta_deg"][:1], [0.1])
    w1, w3 = 1 / 1.0, 1 / 1.0  # 2000/10 is one scale from 1000/10 and from 2000/20
    assert s["theta_deg"][1] == pytest.approx(np.sqrt((w1 * 0.01 + w3 * 0.04) / (w1 + w3)))
    assert np.isnan(s["imep_pct"]).all()
    # the load not known: the load terms dropped, 2000 rpm is both points at 2000 rpm
    assert float(U.point_sigma(cal, 2000.0, None)["pmax_pct"]) == pytest.approx(np.sqrt((9.0 + 4.0) / 2))
    # without per-point sigmas (one recording, or a model of format 1): the pooled sigma everywhere
    flat = U.point_sigma({k: v for k, v in cal.items() if k != "points"}, np.array([1000.0, 1700.0]), 15.0)
    np.testing.assert_allclose(flat["pmax_pct"], 9.0)


MAP = {"format": 1, "points": [[1000.0, 10.0], [2000.0, 20.0], [2000.0, None]], "speed_scale_rpm": 500.0,
       "load_scale_nm": 5.0, "per_distance": {"pmax_pct": 2.0, "theta_deg": 0.4, "imep_pct": 1.0}}


def test_the_map_term_grows_with_the_distance_to_the_nearest_trained_point():
    m = U.map_sigma(MAP, np.array([1000.0, 1250.0, 1500.0]), 10.0)
    # d = 0 at a trained point; 0.5 speed scales from (1000, 10); 1500 rpm: 1.0 from (1000, 10) or from
    # (2000, None), whose load is not known (the load term dropped)
    np.testing.assert_allclose(m["pmax_pct"], [0.0, 1.0, 2.0])
    np.testing.assert_allclose(m["theta_deg"], [0.0, 0.2, 0.4])
    far = U.map_sigma({**MAP, "points": [[1000.0, 10.0]]}, 1000.0, 20.0)
    assert float(far["pmax_pct"]) == pytest.approx(2.0 * 2.0)  # two load scales away
    assert float(U.map_sigma({**MAP, "load_scale_nm": None, "points": [[1000.0, 10.0]]}, 1000.0, 20.0)["pmax_pct"]) \
        == 0.0
    assert float(U.map_sigma(MAP, 1700.0, None)["pmax_pct"]) == pytest.approx(2.0 * 0.6)
    assert all(float(v) == 0.0 for v in U.map_sigma(None, 1234.0, 5.0).values())
    for bad, what in (({**MAP, "format": 3}, "format"), ({**MAP, "points": []}, "points"),
                      ({**MAP, "speed_scale_rpm": 0}, "speed_scale_rpm"),
                      ({**MAP, "per_distance": {"pmax_pct": 1.0}}, "theta_deg")):
        with pytest.raises(ValueError, match=rf"provenance\.map_uncertainty\..*{what}"):
            U.map_sigma(bad, 1000.0, 10.0)


def test_the_map_term_has_its_floor_between_two_speeds_that_straddle_a_mode():
    floor = {"speed_rpm": [1000.0, 2000.0], "sigma": {"pmax_pct": 2.5, "theta_deg": 1.0, "imep_pct": 6.0}}
    doc = {**MAP, "format": 2, "mode_floors": [floor]}
    s = np.array([900.0, 1000.0, 1250.0, 1500.0, 2000.0])
    m, plain = U.map_sigma(doc, s, 10.0), U.map_sigma(MAP, s, 10.0)
    shape = np.array([0.0, 0.0, 0.75, 1.0, 0.0])  # 4 (s - lo)(hi - s) / (hi - lo)^2 inside, 0 outside
    for f, v in floor["sigma"].items():
        np.testing.assert_allclose(m[f], np.maximum(plain[f], v * shape))
    assert float(U.map_sigma(doc, 1500.0, 10.0)["pmax_pct"]) == 2.5  # above 2.0 x 0.5 of the slope
    # a document of format 1 reads as written: no floor
    np.testing.assert_allclose(U.map_sigma({**MAP, "mode_floors": [floor]}, s, 10.0)["pmax_pct"], plain["pmax_pct"])
    for bad, what in (({**floor, "speed_rpm": [2000.0, 1000.0]}, "speed_rpm"),
                      ({**floor, "sigma": {"pmax_pct": 1.0}}, "theta_deg")):
        with pytest.raises(ValueError, match=rf"provenance\.map_uncertainty\.mode_floors\[0\]\..*{what}"):
            U.map_sigma({**doc, "mode_floors": [bad]}, 1500.0, 10.0)


def test_cycle_sigma_adds_the_map_term_in_quadrature():
    # a calibration of format 1 (written before the per-point sigmas): its pooled sigma, as it was
    cal = {"format": 1, "methods": {"RAGD": {"pmax_pct": 3.0, "theta_deg": 0.3, "imep_pct": None, "cycles": 40}}}
    s = U.cycle_sigma({"uncertainty": cal, "map_uncertainty": MAP}, "RAGD", np.array([1000.0, 1500.0]), 10.0)
    np.testing.assert_allclose(s["pmax_pct"], [3.0, np.hypot(3.0, 2.0)])
    assert np.isnan(s["imep_pct"]).all()
    s0 = U.cycle_sigma({"uncertainty": cal}, "RAGD", np.array([1500.0]), 10.0)
    np.testing.assert_allclose(s0["pmax_pct"], [3.0])


def test_the_network_term_is_its_gap_to_its_prior_beyond_the_validated_one():
    cal = {"pmax_pct": 1.0, "theta_deg": 0.1, "imep_pct": 1.0, "cycles": 20, "speed_scale_rpm": 1000.0,
           "load_scale_nm": None, "prior_gap": {"pmax_pct": 0.5, "theta_deg": 0.05, "imep_pct": None},
           "points": [{"speed_rpm": 1000.0, "load_nm": None, "prior_gap": {"pmax_pct": 0.3, "theta_deg": 0.0,
                                                                            "imep_pct": None}},
                      {"speed_rpm": 2000.0, "load_nm": None, "prior_gap": {"pmax_pct": 0.4, "theta_deg": 0.1,
                                                                            "imep_pct": None}}]}
    gap = {"pmax_pct": np.array([[0.3, 0.5], [0.2, 1.3]]), "theta_deg": np.array([[0.3, 0.0], [0.2, 0.1]]),
           "imep_pct": np.full((2, 2), 4.0)}
    net = U.gap_sigma(cal, gap, np.array([1000.0, 1500.0]), None)
    # at 1000 rpm the validated gap is 0.3: a cycle that departs no more adds nothing, 0.5 adds 0.4
    np.testing.assert_allclose(net["pmax_pct"][0], [0.0, 0.4], atol=1e-12)
    # half-way the validated gap^2 is the mean of the squares, 0.125
    np.testing.assert_allclose(net["pmax_pct"][1], [0.0, np.sqrt(1.69 - 0.125)])
    np.testing.assert_allclose(net["theta_deg"], [[0.3, 0.0], [np.sqrt(0.04 - 0.005), np.sqrt(0.01 - 0.005)]])
    np.testing.assert_allclose(net["imep_pct"], 0.0)  # no validated gap of IMEP: no term
    # one recording (no points): its pooled gap everywhere; without a gap in the calibration: no term
    one = U.gap_sigma({k: v for k, v in cal.items() if k != "points"}, gap, np.array([1000.0, 1500.0]), None)
    np.testing.assert_allclose(one["pmax_pct"], np.sqrt(np.maximum(gap["pmax_pct"] ** 2 - 0.25, 0.0)))
    assert U.gap_sigma({k: v for k, v in cal.items() if k != "prior_gap"}, gap, 1000.0, None) is None


def test_half_widths_coverage_and_wide_cycles():
    sigma = {"pmax_pct": np.array([1.0, 4.0]), "theta_deg": 0.5, "imep_pct": 2.0}
    pmax = np.array([[50.0, 40.0], [50.0, 40.0]])
    h = U.half_widths(sigma, pmax, np.array([[4.0, 4.0], [4.0, 4.0]]))
    np.testing.assert_allclose(h["pmax_band_bar"], [[1.0, 0.8], [4.0, 3.2]])
    np.testing.assert_allclose(h["theta_pmax_band_deg"], 1.0)
    np.testing.assert_allclose(h["imep_net_band_bar"], 0.16)
    assert U.wide_cycles(h["pmax_band_bar"], pmax).tolist() == [False, True]  # 8 % > MAX_BAND_PCT
    assert U.wide_cycles(h["pmax_band_bar"], pmax, limit_pct=10.0).tolist() == [False, False]
    e = errors(pmax, pmax + np.array([[0.5, -0.9], [3.0, np.nan]]), theta_err=np.array([[0.2, 1.5], [0.0, 0.0]]),
               imep_meas=[[4.0, 4.0], [4.0, 4.0]], imep_pred=[[4.1, 4.0], [4.2, 4.0]])
    cov = U.coverage(e, h)
    assert cov == {"pmax_pct": pytest.approx(2 / 3), "theta_deg": 0.75, "imep_pct": 0.75}


@pytest.fixture(scope="module")
def engine_b(tmp_path_factory):
    """Study engine "b" at 1200 rpm 15 Nm, 300 cycles, processed, and a model trained on it with
    the default split (100 / 40 / gap 10) and 60 epochs (the default is 1000: few epochs make a
    worse RAGD, not a worse calibration)."""
    from crankpress.acquire.capture import record
    from crankpress.acquire.sim.config import SimConfig
    from crankpress.acquire.sim.testbed import SimTestBed
    from crankpress.cli import main
    from crankpress.cli.study import SIM_ENGINES

    d = tmp_path_factory.mktemp("engine_b")
    cfg = SimConfig().replace(**SIM_ENGINES["b"])
    record(SimTestBed(cfg, speed_rpm=1200, load_nm=15, cycles=300, seed=7), d / "b.mcap", progress=False)
    assert main(["process", str(d / "b.mcap"), "-o", str(d / "b_p.mcap"), "-q"]) == 0
    assert main(["train", str(d / "b_p.mcap"), "-o", str(d / "m"), "--epochs", "60", "-q", "--viewer", "none"]) == 0
    return d


@pytest.mark.slow
def test_the_band_covers_90_to_99_percent_of_unseen_cycles_on_engine_b(engine_b):
    from crankpress.model.estimator import label_of
    from crankpress.model.workflow import evaluate, load_bundle
    from crankpress.process.dataset import load_cycles

    bundle = load_bundle(engine_b / "m.json")
    cs = load_cycles(engine_b / "b_p.mcap")
    test = np.flatnonzero(np.isin(cs.cycles, bundle.provenance["test_cycles"]))
    assert len(test) > 100 and bundle.provenance["uncertainty"]["methods"]["RAGD"]["cycles"] == 40
    _, per_cycle = evaluate(bundle, cs, test)
    whole = evaluate(bundle, cs)[1]
    shares = {}
    for key in bundle.estimators:  # every estimator has its band: the default model may be any of them
        half = U.band_of(bundle, key, cs, whole[key])
        assert half is not None, label_of(key)
        shares[label_of(key)] = U.coverage(per_cycle[key], {f: v[test] for f, v in half.items()})
    assert all(0.90 <= shares["RAGD"][f] <= 0.99 for f in U.FIGURES), shares["RAGD"]
    # the lagged inverse (the best on validation here) too
    assert all(0.90 <= shares["lagged inverse"][f] <= 0.99 for f in U.FIGURES), shares["lagged inverse"]


@pytest.mark.slow
def test_predict_writes_the_band_and_warns_when_it_is_wide(engine_b, capsys):
    from crankpress.cli import main
    from crankpress.recording import blocks as B
    from crankpress.recording.reader import open_recording

    out = engine_b / "pred.mcap"
    assert main(["predict", "--model", str(engine_b / "m.json"), str(engine_b / "b_p.mcap"), "-o", str(out),
                 "--max-band-pct", "1", "--method", "ragd_alone"]) == 0
    captured = capsys.readouterr()
    warnings = [line for line in captured.err.splitlines() if line.startswith("warning: b_p.mcap: the 2-sigma band")]
    assert len(warnings) == 1  # one line per recording (wrapped lines do not start so)
    assert "with a 2-sigma band of Pmax wider than 1 %" in captured.out
    rec = open_recording(out)
    band = rec.metadata["prediction"]["band"]
    sigma = json.loads((engine_b / "m.json").read_text())["provenance"]["uncertainty"]["methods"]["RAGD alone"]
    assert band["source"] == "validation cycles" and band["cycles"] == 40 and band["method"] == "RAGD alone"
    assert band["sigma"]["pmax_pct"] == sigma["pmax_pct"] and band["map_term"] is False
    cm = [b for _, _, b in rec.iter_messages(["/model/cycles"]) if isinstance(b, B.CycleMetrics)]
    wide = {m.cycle for m in cm if m.pmax_band_bar > 0.01 * m.pmax_bar}
    assert band["wide_cycles"] == len(wide) > 0
    for m in cm:
        assert m.pmax_band_bar == pytest.approx(2 * sigma["pmax_pct"] / 100 * m.pmax_bar, rel=1e-9)
        assert m.theta_pmax_band_deg == pytest.approx(2 * sigma["theta_deg"], rel=1e-9)
    # a limit wider than every band: no warning, nothing counted
    assert main(["predict", "--model", str(engine_b / "m.json"), str(engine_b / "b_p.mcap"), "-o", str(out),
                 "--overwrite", "--max-band-pct", "99"]) == 0
    assert "2-sigma band" not in capsys.readouterr().err
    assert open_recording(out).metadata["prediction"]["band"]["wide_cycles"] == 0


def _edited_model(engine_b, tmp_path, edit):
    """A copy of engine b's model in ``tmp_path`` whose main document ``edit(doc)`` changed."""
    doc = json.loads((engine_b / "m.json").read_text())
    edit(doc)
    for src in engine_b.glob("m.*"):
        if src.name != "m.json":
            (tmp_path / src.name).write_bytes(src.read_bytes())
    (tmp_path / "m.json").write_text(json.dumps(doc))
    return tmp_path / "m.json"


@pytest.mark.slow
def test_predict_adds_the_map_term_at_the_cycles_speed(engine_b, tmp_path):
    """The map check's document (trained points 1000 and 1400 rpm, 100 rpm per distance): at
    1200 rpm, 2 distances from both, sigma = sqrt(sigma_cycle^2 + (2 k)^2)."""
    from crankpress.cli import main
    from crankpress.model.multi import cycle_speed_rpm
    from crankpress.process.dataset import load_cycles
    from crankpress.recording import blocks as B
    from crankpress.recording.reader import open_recording

    per = {"pmax_pct": 3.0, "theta_deg": 0.5, "imep_pct": 2.0}
    doc_map = {"format": 1, "points": [[1000.0, None], [1400.0, 15.0]], "speed_scale_rpm": 100.0,
               "load_scale_nm": None, "per_distance": per}
    def edit(doc):  # the map term alone: the network's gap to its prior left out, as a model without it
        doc["provenance"]["map_uncertainty"] = doc_map
        for entry in doc["provenance"]["uncertainty"]["methods"].values():
            entry.pop("prior_gap", None)

    model = _edited_model(engine_b, tmp_path, edit)
    out = tmp_path / "pred.mcap"
    assert main(["predict", "--model", str(model), str(engine_b / "b_p.mcap"), "-o", str(out), "-q"]) == 0
    rec = open_recording(out)
    assert rec.metadata["prediction"]["band"]["map_term"] is True
    sigma = json.loads(model.read_text())["provenance"]["uncertainty"]["methods"]["RAGD"]
    cs = load_cycles(engine_b / "b_p.mcap")
    d = np.minimum(np.abs(cycle_speed_rpm(cs) - 1000.0), np.abs(cycle_speed_rpm(cs) - 1400.0)) / 100.0
    assert np.all(np.abs(d - 2.0) < 0.2)  # 1200 rpm
    by_cycle = dict(zip(cs.cycles.tolist(), d, strict=True))
    cm = [b for _, _, b in rec.iter_messages(["/model/cycles"]) if isinstance(b, B.CycleMetrics)]
    for m in cm:
        dist = by_cycle[m.cycle]
        assert m.theta_pmax_band_deg == pytest.approx(2 * np.hypot(sigma["theta_deg"], per["theta_deg"] * dist))
        assert m.pmax_band_bar == pytest.approx(2 * np.hypot(sigma["pmax_pct"], per["pmax_pct"] * dist) / 100
                                                * m.pmax_bar)


@pytest.mark.slow
def test_no_band_outside_the_validity_range(engine_b, tmp_path, capsys):
    """A model whose trained speeds (here edited to 1500-1600 rpm) do not hold the recording's 1200 rpm:
    the validation cycles say nothing of the error there (a one-point model's band stayed +-0.16 %
    against a 36 % error), so its cycles are written without a band, counted and warned of; inside the
    range the band is written as before."""
    from crankpress.cli import main
    from crankpress.model.multi import VALIDITY_KEY
    from crankpress.recording import blocks as B
    from crankpress.recording.reader import open_recording

    def edit(doc):
        doc["provenance"][VALIDITY_KEY]["speed_rpm"] = [1500.0, 1600.0]

    model = _edited_model(engine_b, tmp_path, edit)
    out = tmp_path / "pred.mcap"
    assert main(["predict", "--model", str(model), str(engine_b / "b_p.mcap"), "-o", str(out)]) == 0
    err = " ".join(capsys.readouterr().err.split())
    assert "outside the model's validity range are written without an error bar" in err
    rec = open_recording(out)
    cm = [b for _, _, b in rec.iter_messages(["/model/cycles"]) if isinstance(b, B.CycleMetrics)]
    n = len({m.cycle for m in cm})
    assert n > 100 and rec.metadata["prediction"]["band"]["outside_cycles"] == n
    assert rec.metadata["prediction"]["outside_validity_cycles"] == n
    assert all(np.isnan([m.pmax_band_bar, m.theta_pmax_band_deg, m.imep_net_band_bar]).all() for m in cm)
    assert all(np.isfinite(m.pmax_bar) for m in cm)  # the reconstruction itself is written
    inside = tmp_path / "inside.mcap"
    assert main(["predict", "--model", str(engine_b / "m.json"), str(engine_b / "b_p.mcap"), "-o", str(inside),
                 "-q"]) == 0
    rec = open_recording(inside)
    assert rec.metadata["prediction"]["band"]["outside_cycles"] == 0
    assert all(np.isfinite(b.pmax_band_bar) for _, _, b in rec.iter_messages(["/model/cycles"])
               if isinstance(b, B.CycleMetrics))


@pytest.mark.slow
def test_a_damaged_calibration_is_named_with_the_model_file(engine_b, tmp_path, capsys):
    from crankpress.cli import main

    def damage(doc):
        doc["provenance"]["uncertainty"]["methods"]["RAGD"]["pmax_pct"] = "wide"

    _edited_model(engine_b, tmp_path, damage)
    assert main(["predict", "--model", str(tmp_path / "m.json"), str(engine_b / "b_p.mcap"),
                 "-o", str(tmp_path / "pred.mcap")]) == 2
    err = capsys.readouterr().err
    assert "m.json: provenance.uncertainty.methods['RAGD'].pmax_pct must be a finite number" in " ".join(err.split())
    assert not (tmp_path / "pred.mcap").exists()


@pytest.fixture(scope="module")
def engine_d_two_points(tmp_path_factory):
    """Study engine "d" (dual-mass flywheel) at 1000 rpm 20 Nm, where the twist crosses the lash and
    the stop, and 2000 rpm 10 Nm: 130 cycles each, processed; the multi-condition split (30 train,
    10 validation, the rest unseen), RAGD on its prior with 1 epoch (the prior carries it)."""
    from crankpress.acquire.capture import record
    from crankpress.acquire.sim.config import SimConfig
    from crankpress.acquire.sim.testbed import SimTestBed
    from crankpress.cli import main
    from crankpress.cli.study import SIM_ENGINES
    from crankpress.model.workflow import TrainSettings, train_recordings
    from crankpress.process.dataset import load_cycles

    d = tmp_path_factory.mktemp("engine_d")
    cfg = SimConfig().replace(**SIM_ENGINES["d"])
    sets = []
    for rpm, nm in ((1000, 20), (2000, 10)):
        record(SimTestBed(cfg, speed_rpm=rpm, load_nm=nm, cycles=130, seed=3), d / f"d{rpm}.mcap", progress=False)
        assert main(["process", str(d / f"d{rpm}.mcap"), "-o", str(d / f"d{rpm}_p.mcap"), "-q"]) == 0
        sets.append(load_cycles(d / f"d{rpm}_p.mcap"))
    return train_recordings(sets, TrainSettings(inputs=("alpha", "omega"), prior=EstimatorKind.LAGGED_INVERSE,
                                                epochs=1, hidden=2, train_cycles=30, val_cycles=10, gap=0,
                                                baselines=False))


@pytest.mark.slow
def test_the_band_covers_95_percent_within_sampling_at_each_trained_point_of_engine_d(engine_d_two_points):
    """The model errs 3x more at 1000/20 than at 2000/10: one sigma pooled over both points covers
    99.3-99.6 % at 2000/10 (too wide; 92 % at 1000/20), each point's own 91-99 %. The range asked of
    each point is that of a 95 % band scored on its ~90 test cycles: 95 % - 2 binomial standard
    errors (90.4 % for 89 cycles; the cylinders of a cycle are not independent draws) at least, and
    at most what a band whose sigma comes from the point's 30 validation cylinder cycles covers when
    that sigma comes out at its 97.5 % quantile (chi-squared, 29 degrees of freedom: 2 x 1.256 sigma covers
    98.8 %) plus 2 binomial standard errors: above 100 %, so a wide band passes (on another machine
    the simulator's last bits moved engine d's angle at 2000/10 to 99.6 %, one miss in 267)."""
    from crankpress.model.workflow import evaluate

    t = engine_d_two_points
    bundle = t.trained
    doc = bundle.provenance["uncertainty"]
    assert doc["format"] == 2 and len(doc["methods"]["RAGD"]["points"]) == 2
    assert all(r["prior_gap"]["pmax_pct"] >= 0 for r in doc["methods"]["RAGD"]["points"])  # RAGD on its prior
    own = [r["pmax_pct"] for r in doc["methods"]["RAGD"]["points"]]
    assert own[0] > 2.0 * own[1]  # 1000/20 is the harder point
    for cs, part in zip(t.sets, t.parts, strict=True):
        assert len(part.test) > 80
        whole = evaluate(bundle, cs)[1][EstimatorKind.RAGD]
        scored = evaluate(bundle, cs, part.test)[1][EstimatorKind.RAGD]
        half = U.band_of(bundle, EstimatorKind.RAGD, cs, whole)
        shares = U.coverage(scored, {f: v[part.test] for f, v in half.items()})
        se = np.sqrt(0.95 * 0.05 / len(part.test))
        n_val = 3 * len(part.val)  # cylinder cycles the point's sigma is calibrated on
        high = 2.0 * norm.cdf(2.0 * np.sqrt(chi2.ppf(0.975, n_val - 1) / (n_val - 1))) - 1.0 + 2 * se
        assert all(0.95 - 2 * se <= shares[f] <= high for f in U.FIGURES), (shares, se, high)


@pytest.mark.slow
def test_a_model_of_format_1_predicts_the_band_it_did(engine_b, tmp_path):
    """A calibration written before the per-point sigmas and the network's term: its pooled sigma,
    2 sigma of it on every cycle, whatever the network does."""
    from crankpress.cli import main
    from crankpress.recording import blocks as B
    from crankpress.recording.reader import open_recording

    old = {"format": 1, "confidence": 0.9,
           "methods": {"RAGD": {"pmax_pct": 0.7, "theta_deg": 0.2, "imep_pct": 1.5, "cycles": 40}}}
    model = _edited_model(engine_b, tmp_path, lambda d: d["provenance"].__setitem__("uncertainty", old))
    out = tmp_path / "pred.mcap"
    assert main(["predict", "--model", str(model), str(engine_b / "b_p.mcap"), "-o", str(out), "-q",
                 "--method", "ragd"]) == 0
    rec = open_recording(out)
    band = rec.metadata["prediction"]["band"]
    assert band["confidence"] == 0.9 and band["per_point"] is False and band["sigma"]["pmax_pct"] == 0.7
    cm = [b for _, _, b in rec.iter_messages(["/model/cycles"]) if isinstance(b, B.CycleMetrics)]
    assert len(cm) > 100
    for m in cm:
        assert m.pmax_band_bar == pytest.approx(2 * 0.7 / 100 * m.pmax_bar, rel=1e-9)
        assert m.theta_pmax_band_deg == pytest.approx(0.4, rel=1e-9)
