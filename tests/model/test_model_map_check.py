"""Leave one point out, where to measure next and the map term of the error bar.

A 1.2 l three-cylinder (not the simulator's default: 77 x 86 mm, its own encoder pattern and
index angle) whose crank-dynamometer coupling has its mode at 40 Hz: the firing frequency meets
it at 1600 rpm, between the trained 1400 and 2000 rpm (1000 rpm: 25 Hz). The encoder is
calibrated from the engine's own coast-down, as `crankpress calibrate` does.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from crankpress.acquire.capture import record
from crankpress.acquire.sim.config import SimConfig
from crankpress.acquire.sim.testbed import SimTestBed
from crankpress.cli import main
from crankpress.model.baselines import LaggedInverse
from crankpress.model.evaluate import cycle_errors
from crankpress.model.map_check import (
    MAP_CHECK_KEY,
    MAP_UNCERTAINTY_KEY,
    MODE_BIAS_PER_RAD,
    extrapolation_factor,
    map_check,
)
from crankpress.model.workflow import Split, cycle_theta0_deg, input_arrays
from crankpress.process.calibration import calibrate_recording
from crankpress.process.dataset import load_cycles
from crankpress.process.offline import process_recording

CFG = SimConfig().replace(engine={"bore_m": 0.077, "stroke_m": 0.086, "conrod_m": 0.140, "compression_ratio": 10.2},
                          crank_train={"j0_kg_m2": 0.10, "reciprocating_mass_kg": 0.36},
                          coupling={"mode_hz": 40.0, "damping_ratio": 0.06},
                          encoder={"index_angle_deg": 0.5, "seed": 2207}, counters={"jitter_ns": 20.0})
SPEEDS = (1000, 1400, 2000)
CYCLES = 60


@pytest.fixture(scope="module")
def points(tmp_path_factory):
    """Processed recordings ``p{rpm}.mcap`` at 10 Nm, encoder calibrated by a coast-down."""
    d = tmp_path_factory.mktemp("mapcheck")
    record(SimTestBed(CFG, mode="coast_down"), d / "coast.mcap", progress=False)
    cal = calibrate_recording(d / "coast.mcap")
    for i, rpm in enumerate(SPEEDS):
        record(SimTestBed(CFG, speed_rpm=rpm, load_nm=10, cycles=CYCLES, seed=100 + i), d / f"r{rpm}.mcap",
               progress=False)
        process_recording(d / f"r{rpm}.mcap", d / f"p{rpm}.mcap", calibration=cal, progress=False)
    return d


def _train(d, speeds, out, capsys):
    """``crankpress train`` on ``speeds`` (a tiny network: the map check refits the prior only; the
    driveline is not decoupled, so that the refits by hand are the plain lagged inverse)."""
    files = [str(d / f"p{rpm}.mcap") for rpm in speeds]
    argv = ["train", *files, "-o", str(d / out), "--epochs", "2", "--hidden", "2", "-q", "--driveline", "none"]
    assert main(argv) == 0
    return json.loads((d / f"{out}.json").read_text())["provenance"], capsys.readouterr().out


@pytest.mark.slow
def test_leave_one_point_out_against_a_refit_by_hand_and_the_suggestion_between_1400_and_2000(points, capsys):
    prov, out = _train(points, SPEEDS, "m", capsys)
    doc = prov[MAP_CHECK_KEY]
    sets = [load_cycles(points / f"p{rpm}.mcap") for rpm in SPEEDS]
    recs = prov["recordings"]

    def idx(i, key):  # cycle numbers of the provenance -> indices into the recording
        return np.flatnonzero(np.isin(sets[i].cycles, recs[i][f"{key}_cycles"]))

    def refit(which):
        est = LaggedInverse(omega_index=1, alpha_index=0, step_deg=float(sets[0].step_deg))
        u = [input_arrays(sets[i], ("alpha", "omega")) for i in range(3)]
        est.fit(np.concatenate([u[i][idx(i, "train")] for i in which]),
                np.concatenate([sets[i].merged_bar[idx(i, "train")] for i in which]),
                np.concatenate([u[i][idx(i, "val")] for i in which]),
                np.concatenate([sets[i].merged_bar[idx(i, "val")] for i in which]))
        return est

    def errors(est, i):
        cs, val = sets[i], idx(i, "val")
        pred = est.predict(input_arrays(cs, ("alpha", "omega")))
        return cycle_errors(pred[val], cs.merged_bar[val], theta0_deg=cycle_theta0_deg(cs), step_deg=cs.step_deg,
                            firing_tdc_deg=cs.firing_tdc_deg, window_deg=cs.owner_window_deg,
                            geometry=cs.engine.corrected_geometry(), p_cyl_meas_bar=cs.pressure_bar[val])

    full = refit([0, 1, 2])
    ratios = []
    for i, row in enumerate(doc["lopo"]):
        assert row["speed_rpm"] == pytest.approx(SPEEDS[i], rel=0.01) and row["load_nm"] == 10
        lopo, alls = errors(refit([j for j in range(3) if j != i]), i), errors(full, i)
        for e, which in ((lopo, "lopo"), (alls, "all")):
            for key, a in (("pmax_pct", e.pmax_err_pct), ("theta_deg", e.theta_err_deg),
                           ("imep_pct", e.imep_err_pct)):
                a = a[np.isfinite(a)]
                assert row[which][key]["bias"] == pytest.approx(a.mean(), rel=1e-9, abs=1e-12)
                assert row[which][key]["mean_abs"] == pytest.approx(np.abs(a).mean(), rel=1e-9, abs=1e-12)
        # the left-out point costs more than the cycle-to-cycle error of the prior that saw it
        assert row["lopo"]["pmax_pct"]["mean_abs"] > 3 * row["all"]["pmax_pct"]["mean_abs"]
        assert row["extrapolation"] == (i != 1)  # 1000 and 2000 lie outside the others' speeds
        assert row["distance"] == pytest.approx(min(abs(SPEEDS[i] - SPEEDS[j]) for j in range(3) if j != i) / 1000,
                                                rel=0.01)
        pm = lopo.pmax_err_pct[np.isfinite(lopo.pmax_err_pct)]
        pa = alls.pmax_err_pct[np.isfinite(alls.pmax_err_pct)]
        excess = math.sqrt(max(np.mean(pm ** 2) - np.mean(pa ** 2), 0.0))
        # left out 1000: extrapolated 0.4 speed scales beyond 1400-2000 (0.6); left out 2000: 0.6 beyond 1000-1400
        sp = [r["speed_rpm"] for r in doc["lopo"]]
        base = None if i == 1 else abs(sp[2 - i] - sp[1]) / prov[MAP_UNCERTAINTY_KEY]["speed_scale_rpm"]
        factor = 1.0 if base is None else extrapolation_factor(row["distance"], base)
        ratios.append(excess / row["distance"] / factor)
    mu = prov[MAP_UNCERTAINTY_KEY]
    assert mu["format"] == 2 and mu["load_scale_nm"] is None  # one load: the load terms dropped
    assert mu["speed_scale_rpm"] == pytest.approx(1000, rel=0.01)
    assert [p[1] for p in mu["points"]] == [10, 10, 10]
    lopo_slope = math.sqrt(np.mean(np.square(ratios)))
    assert doc["per_distance"]["lopo"]["pmax_pct"] == pytest.approx(lopo_slope, rel=1e-9)

    def response(i):  # least squares over the training cycles: A_k = H P_k + c, k = 3 (firing harmonic)
        cs, tr = sets[i], idx(i, "train")
        a, p = (np.fft.rfft(x[tr], axis=1)[:, 3] for x in (cs.alpha_rad_s2, cs.merged_bar))
        return np.linalg.lstsq(np.stack([p, np.ones_like(p)], axis=1), a, rcond=None)[0][0]

    first = doc["suggestions"][0]
    turn = abs(np.degrees(np.angle(response(2) / response(1))))
    assert first["turn_deg"] == pytest.approx(turn, rel=1e-6)
    assert first["distance_mid"] == pytest.approx(0.3, rel=0.02)  # 1700 rpm, 300 rpm from 1400 and 2000
    mode_slope = MODE_BIAS_PER_RAD["pmax_pct"] * np.radians(turn) / first["distance_mid"]
    assert mu["per_distance"]["pmax_pct"] == pytest.approx(max(lopo_slope, mode_slope), rel=1e-6)
    # the floor between the two speeds the mode lies between, Pmax's at the warning limit of predict
    [floor] = mu["mode_floors"]
    assert floor["speed_rpm"] == pytest.approx([1400, 2000], rel=0.01) and floor["sigma"]["pmax_pct"] == 2.5
    assert 1400 < first["speed_rpm"] < 2000 and first["mode"]
    assert first["between"] == ["p1400.mcap", "p2000.mcap"]
    assert first["firing_hz"] == pytest.approx([35, 50], rel=0.01)
    assert not doc["suggestions"][1]["mode"]  # 1000-1400 rpm: below the mode
    assert "where to measure next:" in out and "a driveline mode lies between them" in out
    tail = out[out.index("leave one point out"):]
    assert all(len(line) <= 100 for line in tail.splitlines())
    assert main(["model-info", "--model", str(points / "m.json")]) == 0
    shown = capsys.readouterr().out
    assert tail.strip() in shown  # the same table and suggestions for the stored model


def test_a_suggestion_where_the_held_out_recording_lies_says_to_train_on_it(points, tmp_path):
    """Trained at 1000 and 2000 rpm with 1500 rpm held out: the point to measure next, 1500 rpm, is the
    held-out recording's (before, the advice was to measure it again); 1400 rpm held out is another point."""
    from crankpress.model.multi import multi_split

    record(SimTestBed(CFG, speed_rpm=1500, load_nm=10, cycles=CYCLES, seed=150), tmp_path / "r1500.mcap",
           progress=False)
    process_recording(tmp_path / "r1500.mcap", tmp_path / "p1500.mcap", calibration=calibrate_recording(
        points / "coast.mcap"), progress=False)
    for held, path, named in ((1500, tmp_path / "p1500.mcap", True), (1400, points / "p1400.mcap", False)):
        sets = [load_cycles(points / "p1000.mcap"), load_cycles(points / "p2000.mcap"), load_cycles(path)]
        names = ["p1000.mcap", "p2000.mcap", f"p{held}.mcap"]
        ms = multi_split(sets, n_train=None, n_val=None, gap=None, block_cycles=10, holdout=2, names=names)
        (s,) = map_check(sets, ms.parts, ("alpha", "omega"), names)[MAP_CHECK_KEY]["suggestions"]
        assert s["speed_rpm"] == 1500
        assert (s.get("held_out") == "p1500.mcap") is named
        assert s["reason"].endswith("; the held-out recording p1500.mcap lies there: train on it too (without "
                                    "--holdout-point)") is named


def test_one_or_two_points_say_that_no_interpolation_error_can_be_estimated(points):
    sets = [load_cycles(points / f"p{rpm}.mcap") for rpm in (1400, 2000)]
    parts = [Split.choose(len(c)) for c in sets]
    for n in (1, 2):
        out = map_check(sets[:n], parts[:n], ("alpha", "omega"), ["a", "b"][:n])
        doc = out[MAP_CHECK_KEY]
        assert MAP_UNCERTAINTY_KEY not in out and doc["lopo"] is None
        assert "no interpolation error can be estimated" in doc["note"]
        assert "every other operating point is an extrapolation" in doc["note"]
        assert len(doc["suggestions"]) == n - 1  # two points: the one pair between them
    assert doc["suggestions"][0]["mode"] and 1400 < doc["suggestions"][0]["speed_rpm"] < 2000


FOUR = SimConfig().replace(engine={"bore_m": 0.0805, "stroke_m": 0.0882, "conrod_m": 0.1436, "compression_ratio": 10.3,
                                   "n_cylinders": 4, "firing_tdc_deg": (0.0, 540.0, 180.0, 360.0)},
                           crank_train={"j0_kg_m2": 0.14, "reciprocating_mass_kg": 0.45},
                           coupling={"mode_hz": 21.0, "damping_ratio": 0.06}, encoder={"seed": 77},
                           adc={"channels": ("p_cyl1", "p_cyl2", "p_cyl3", "p_cyl4", "p_man")})


@pytest.mark.slow
def test_no_mode_where_the_reciprocating_torque_shares_the_firing_order(tmp_path):
    """A four-cylinder at 2200 rpm, 15 and 30 Nm, its mode at 21 Hz (firing 73 Hz): the masses'
    torque at the firing order is as large as the gas torque's at 15 Nm and the plain ratio of the
    two harmonics turns by some 170 deg between the loads; the response over cycles does not."""
    record(SimTestBed(FOUR, mode="coast_down"), tmp_path / "coast.mcap", progress=False)
    cal = calibrate_recording(tmp_path / "coast.mcap")
    sets = []
    for i, nm in enumerate((15, 30)):
        record(SimTestBed(FOUR, speed_rpm=2200, load_nm=nm, cycles=40, seed=7 + i), tmp_path / f"r{nm}.mcap",
               progress=False)
        process_recording(tmp_path / f"r{nm}.mcap", tmp_path / f"p{nm}.mcap", calibration=cal, progress=False)
        sets.append(load_cycles(tmp_path / f"p{nm}.mcap"))
    ratio = [np.mean(np.fft.rfft(c.alpha_rad_s2, axis=1)[:, 4] / np.fft.rfft(c.merged_bar, axis=1)[:, 4])
             for c in sets]
    assert abs(np.degrees(np.angle(ratio[1] / ratio[0]))) > 90  # what a plain ratio would call a mode
    doc = map_check(sets, [Split.choose(len(c)) for c in sets], ("alpha", "omega"), ["a", "b"])[MAP_CHECK_KEY]
    (pair,) = doc["suggestions"]
    assert pair["along"] == "load" and not pair["mode"] and pair["turn_deg"] < 15
    assert pair["speed_rpm"] == 2200 and pair["load_nm"] == 22.5
    assert "(firing 73 Hz): no mode between them" in pair["reason"]  # one figure at one speed, not "73-73 Hz"


def test_the_distance_of_the_map_term_and_its_scales():
    from crankpress.model.map_check import distance, scales

    grid = [(1000.0, 10.0), (1000.0, 20.0), (1600.0, 10.0), (1600.0, 20.0)]
    a, b = scales(grid)
    assert (a, b) == (600.0, 10.0)
    assert distance((1300.0, 15.0), grid, a, b) == pytest.approx(math.hypot(0.5, 0.5))
    assert distance((1600.0, 12.0), grid, a, b) == pytest.approx(0.2)
    assert scales([(1000.0, 10.0), (2000.0, None)]) == (1000.0, None)  # a load unknown: the load terms dropped
    assert distance((1500.0, 40.0), [(1000.0, 10.0), (2000.0, None)], 1000.0, None) == pytest.approx(0.5)
    assert scales([(1500.0, 10.0), (1500.0, 30.0)]) == (1500.0, 20.0)  # one speed: scaled by the speed itself


def test_the_extrapolation_factor_is_the_taylor_ratio_of_an_extrapolation_to_a_mid_interval_error():
    # an error with curvature only, f = c x^2: the line through two points `base` apart misses it
    # by (base + d) d c beyond them and by c base^2 / 4 half-way; per unit of distance, their ratio
    for base, d in ((1.0, 1.0), (0.4, 0.6), (0.6, 0.4), (2.0, 0.5)):
        f = np.poly1d([3.0, 0.0, 0.0])
        line = np.poly1d(np.polyfit([0.0, base], f([0.0, base]), 1))
        beyond = abs(f(base + d) - line(base + d)) / d
        middle = abs(f(base / 2) - line(base / 2)) / (base / 2)
        assert extrapolation_factor(d, base) == pytest.approx(beyond / middle, rel=1e-9)
    assert extrapolation_factor(1.0, 1.0) == 4.0  # every corner of a 2 x 2 grid
    with pytest.raises(ValueError, match="base"):
        extrapolation_factor(1.0, 0.0)


@pytest.mark.slow
def test_between_two_speeds_that_straddle_a_decoupled_mode_the_band_is_not_narrow(points):
    """The driveline identified and decoupled (the default): the prior is still off half-way
    between 1400 and 2000 rpm, where the firing frequency crosses the mode, by more than its
    trained points tell; the map term's floor states a band there that holds it."""
    from crankpress.model.estimator import EstimatorKind
    from crankpress.model.uncertainty import BAND_SIGMAS, MAX_BAND_PCT, band_of, coverage
    from crankpress.model.workflow import TrainSettings, evaluate, train_recordings

    mid = points / "p1700.mcap"
    if not mid.exists():
        cal = calibrate_recording(points / "coast.mcap")
        record(SimTestBed(CFG, speed_rpm=1700, load_nm=10, cycles=CYCLES, seed=110), points / "r1700.mcap",
               progress=False)
        process_recording(points / "r1700.mcap", mid, calibration=cal, progress=False)
    sets = [load_cycles(points / f"p{rpm}.mcap") for rpm in SPEEDS]
    t = train_recordings(sets, TrainSettings(epochs=2, hidden=2, train_cycles=30, val_cycles=10, gap=0),
                         names=[f"p{rpm}" for rpm in SPEEDS])
    mu = t.trained.provenance[MAP_UNCERTAINTY_KEY]
    assert t.trained.provenance[MAP_CHECK_KEY]["driveline_decoupled"] is True
    assert [f["speed_rpm"] for f in mu["mode_floors"]] == [pytest.approx([1400, 2000], rel=0.01)]
    cs = load_cycles(mid)
    _, per = evaluate(t.trained, cs)
    key = EstimatorKind.LAGGED_INVERSE
    half = band_of(t.trained, key, cs, per[key])
    assert half is not None
    pct = 100 * half["pmax_band_bar"] / per[key].pmax_pred_bar
    # 1700 rpm: 4 x 300 x 300 / 600^2 = 1, the floor's full value
    assert np.nanmin(pct) >= 0.99 * MAX_BAND_PCT / BAND_SIGMAS * BAND_SIGMAS
    held = coverage(per[key], half)
    assert held["pmax_pct"] >= 0.9, held
