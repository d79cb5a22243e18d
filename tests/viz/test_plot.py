"""`crankpress plot`: every figure of raw, processed and predicted recordings and of a calibration
table as PNG and SVG, on the default 3-cylinder bed and on a 4-cylinder engine at another speed."""

import argparse
import re
import struct
import sys
from pathlib import Path

import numpy as np
import pytest
from helpers.cli import processed_run

from crankpress.acquire.capture import record
from crankpress.acquire.sim.config import SimConfig
from crankpress.acquire.sim.testbed import SimTestBed
from crankpress.cli import main
from crankpress.cli.plot import (
    WHAT_HELP,
    WHATS,
    choose_what,
    operating_point,
    plot_figure,
    pmax_errors,
    read_predicted,
    shown_cycles,
)
from crankpress.process.dataset import load_cycles
from crankpress.recording.reader import open_recording

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
#: A 4-cylinder engine (firing order 1-3-4-2), every cylinder indicated.
FOUR_CYL = SimConfig().replace(engine={"bore_m": 0.0805, "stroke_m": 0.0882, "conrod_m": 0.1436,
                                       "compression_ratio": 10.3, "n_cylinders": 4,
                                       "firing_tdc_deg": (0.0, 540.0, 180.0, 360.0)},
                               crank_train={"j0_kg_m2": 0.14},
                               adc={"channels": ("p_cyl1", "p_cyl2", "p_cyl3", "p_cyl4", "p_man")})
TRAIN = ["--epochs", "3", "--train-cycles", "10", "--val-cycles", "5", "--gap", "0", "-q"]


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """Raw, processed and predicted recordings of the default bed (1000 rpm, 10 Nm) and of a
    4-cylinder engine at 1800 rpm, 15 Nm, and the encoder calibration table."""
    d = processed_run(tmp_path_factory.mktemp("plot"), cycles=22, seed=3, output="p.mcap")
    assert main(["train", str(d / "p.mcap"), "-o", str(d / "m"), *TRAIN]) == 0
    assert main(["predict", "--model", str(d / "m.json"), str(d / "p.mcap"), "-o", str(d / "pred.mcap")]) == 0
    record(SimTestBed(FOUR_CYL, speed_rpm=1800, load_nm=15, cycles=22, seed=4), d / "four.mcap", progress=False)
    assert main(["process", str(d / "four.mcap"), "-o", str(d / "four_p.mcap"), "-q"]) == 0
    assert main(["train", str(d / "four_p.mcap"), "-o", str(d / "m4"), *TRAIN]) == 0
    assert main(["predict", "--model", str(d / "m4.json"), str(d / "four_p.mcap"),
                 "-o", str(d / "four_pred.mcap")]) == 0
    return {"calibration": d / "enc.json", "raw": d / "run.mcap", "processed": d / "p.mcap",
            "predicted": d / "pred.mcap", "raw4": d / "four.mcap", "processed4": d / "four_p.mcap",
            "predicted4": d / "four_pred.mcap"}


def kind_of(key):
    return key.rstrip("4")


#: Text every SVG of a --what holds (axis labels with units).
LABELS = {
    "calibration": ["mark error, true - nominal (arc-seconds)", "mark index"],
    "speed": ["crank speed (rpm)"],
    "pressure": ["crank angle (deg", "pressure (bar)"],
    "pv": ["cylinder volume (cm³)", "cylinder pressure (bar)"],
    "cycles": ["Pmax (bar)", "angle of Pmax (deg after firing TDC)", "net IMEP (bar)", "engine cycle"],
    "reconstruction": ["crank angle (deg", "merged pressure (bar)", "Pmax error (%)", "reconstructed ("],
    "heat-release": ["heat release, net (J)", "heat release rate (J/deg)", "after the cylinder's firing TDC"],
    "dp-dtheta": ["pressure rise rate dp/dθ (bar/deg)", "after the cylinder's firing TDC"],
    "scatter": ["Pmax (bar)", "angle of Pmax (deg after firing TDC)", "net IMEP (bar)", "MFB50 (deg after firing TDC)"],
}
CASES = [(key, what) for key in ("calibration", "raw", "processed", "predicted", "raw4", "processed4", "predicted4")
         for what in WHATS[kind_of(key)]]


def png_size(data: bytes) -> tuple[int, int]:
    assert data[:8] == PNG_SIGNATURE and data[12:16] == b"IHDR"
    return struct.unpack(">II", data[16:24])


@pytest.mark.slow
@pytest.mark.parametrize(("key", "what"), CASES)
def test_every_figure_as_png_and_svg(files, tmp_path, capsys, key, what):
    src = files[key]
    png, svg = tmp_path / f"{what}.png", tmp_path / f"{what}.svg"
    assert main(["plot", str(src), "--what", what, "-o", str(png)]) == 0
    kb = len(png.read_bytes()) / 1024
    assert capsys.readouterr().out.splitlines() == [f"{src}: drawing the {what} figure",
                                                    f"wrote {png}: the {what} figure (PNG, {kb:.0f} kB)"]
    data = png.read_bytes()
    width, height = png_size(data)
    assert (width, height) in ((800, 450), (800, 600))
    assert 5_000 < len(data) < 150_000  # a picture, a few tens of kB
    assert main(["plot", str(src), "--what", what, "-o", str(svg)]) == 0
    text = svg.read_text(encoding="utf-8")
    assert text.lstrip().startswith("<?xml") and "<svg" in text
    for label in LABELS[what]:
        assert label in text, (label, what, key)
    assert src.name in text  # the title names the file ...
    if key != "calibration":  # ... and the operating point
        assert ("1800 rpm, 15 Nm" if key.endswith("4") else "1000 rpm, 10 Nm") in text
    if key.endswith("4") and (what in ("cycles", "reconstruction", "scatter", "heat-release", "dp-dtheta")
                              or (what, key) == ("pressure", "processed4")):
        assert "cylinder 4" in text


@pytest.mark.slow
@pytest.mark.parametrize("key", ["calibration", "raw", "processed", "predicted"])
def test_each_kind_has_its_default_figure(files, tmp_path, capsys, key):
    out = tmp_path / "default.png"
    assert main(["plot", str(files[key]), "-o", str(out)]) == 0
    assert f"the {WHATS[key][0]} figure" in capsys.readouterr().out
    assert png_size(out.read_bytes()) >= (800, 450)


@pytest.mark.slow
def test_a_figure_the_file_cannot_give_names_those_it_can(files, tmp_path, capsys):
    refused = 0
    for key in ("calibration", "raw", "processed", "predicted"):
        for what in set(WHAT_HELP) - set(WHATS[key]):
            out = tmp_path / f"{key}_{what}.png"
            assert main(["plot", str(files[key]), "--what", what, "-o", str(out)]) == 2
            err = capsys.readouterr().err.strip()
            assert err.count("\n") == 0 and err.startswith(f"error: --what {what}: {files[key]}")
            assert all(f"--what {w}" in err for w in WHATS[key]), err
            assert not out.exists()
            refused += 1
    assert refused == sum(len(WHAT_HELP) - len(WHATS[k]) for k in ("calibration", "raw", "processed", "predicted"))


@pytest.mark.slow
def test_an_existing_picture_is_kept_without_overwrite(files, tmp_path, capsys):
    out = tmp_path / "cal.png"
    out.write_bytes(b"keep")
    assert main(["plot", str(files["calibration"]), "-o", str(out)]) == 2
    assert "--overwrite" in capsys.readouterr().err and out.read_bytes() == b"keep"
    assert main(["plot", str(files["calibration"]), "-o", str(out), "--overwrite"]) == 0
    assert out.read_bytes()[:8] == PNG_SIGNATURE
    assert [p.name for p in tmp_path.iterdir()] == ["cal.png"]  # no temporary file left


@pytest.mark.slow
def test_the_same_data_give_the_same_svg(files, tmp_path):
    a, b = tmp_path / "a.svg", tmp_path / "b.svg"
    for out in (a, b):
        assert main(["plot", str(files["processed"]), "--what", "pv", "-o", str(out)]) == 0
    assert a.read_bytes() == b.read_bytes()


@pytest.mark.slow
@pytest.mark.parametrize(("args", "message"), [
    (["-o", "x.jpg"], "-o x.jpg: name a .png or .svg file"),
    (["--cycle", "999", "-o", "x.png"], "--cycle 999: "),
    (["--cylinder", "5", "-o", "x.png"], "--cylinder 5: "),
])
def test_bad_options_are_named(files, tmp_path, monkeypatch, capsys, args, message):
    monkeypatch.chdir(tmp_path)
    assert main(["plot", str(files["processed"]), *args]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1
    assert not any(tmp_path.iterdir())


@pytest.mark.slow
def test_without_matplotlib_the_error_names_the_extra(files, tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "matplotlib", None)  # as if it were not installed
    out = tmp_path / "cal.png"
    assert main(["plot", str(files["calibration"]), "-o", str(out)]) == 2
    assert "pip install 'crankpress[plot]'" in capsys.readouterr().err
    assert not out.exists()


def _args(**kw):
    return argparse.Namespace(**{"what": None, "cycle": None, "count": 1, "cylinder": None, **kw})


@pytest.mark.slow
@pytest.mark.parametrize(("key", "cylinder"), [("processed", 2), ("processed4", 4)])
def test_pv_volumes_are_the_engines(files, key, cylinder):
    cs = load_cycles(files[key])
    geo = cs.engine.corrected_geometry()
    _, fig = plot_figure(files[key], _args(what="pv", cylinder=cylinder, cycle=int(cs.cycles[2])))
    line = fig.axes[0].lines[0]
    v_cm3, p_bar = np.asarray(line.get_xdata()), np.asarray(line.get_ydata())
    assert geo.n_cylinders == (4 if key.endswith("4") else 3)
    assert v_cm3.min() == pytest.approx(geo.clearance_volume_m3 * 1e6, rel=1e-3)
    assert v_cm3.max() == pytest.approx((geo.clearance_volume_m3 + geo.swept_volume_m3) * 1e6, rel=1e-3)
    col = cs.cylinders.index(cylinder)
    assert p_bar.max() == pytest.approx(cs.metrics["pmax_bar"][2, col], rel=0.02)  # the cylinder's own cycle


@pytest.mark.slow
@pytest.mark.parametrize(("key", "cylinder"), [("processed", 3), ("processed4", 2)])
def test_heat_release_and_dp_dtheta_are_the_chains(files, key, cylinder):
    """The traces are the chain's rule (metrics.heat_release_trace) on the cylinder's own -360 .. 360 deg,
    cut here from the file's rows independently of the plot (cylinder 2 of the 4-cylinder engine fires at
    540 deg: its window runs into the next cycle's row); their 50 % crossing is the file's MFB50."""
    from crankpress.process.metrics import MetricsConfig, heat_release_trace

    cs = load_cycles(files[key])
    r = 3
    col = cs.cylinders.index(cylinder)
    tdc = 720.0 * cs.cycles[r] + cs.firing_tdc_deg[col]
    theta = np.concatenate(cs.theta_deg[r - 1:r + 2])
    p = np.concatenate(cs.pressure_bar[r - 1:r + 2, :, col])
    keep = (theta >= tdc - 360.0 - 1e-9) & (theta <= tdc + 360.0 + 1e-9)
    geo = cs.engine.corrected_geometry()
    local = theta[keep] - tdc
    th, q, dq = heat_release_trace(local[0], 1.0, p[keep], geo)
    _, fig = plot_figure(files[key], _args(what="heat-release", cylinder=cylinder, cycle=int(cs.cycles[r])))
    top, bottom = fig.axes
    x, y = np.asarray(top.lines[0].get_xdata()), np.asarray(top.lines[0].get_ydata())
    inside = (x >= th[0] - 1e-9) & (x <= th[-1] + 1e-9)
    np.testing.assert_allclose(x[inside], th)
    np.testing.assert_allclose(y[inside], q, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(np.asarray(bottom.lines[0].get_ydata())[inside], dq, rtol=1e-12, atol=1e-9)
    assert 100.0 < q[-1] < 2000.0  # J: a firing cycle of a 0.3-0.45 l cylinder
    mfb50 = np.interp(0.5 * q[-1], q, th)  # q rises through its half once
    assert mfb50 == pytest.approx(cs.metrics["mfb50_deg"][r, col], abs=0.5)
    assert MetricsConfig().hr_window_deg == top.get_xlim()
    _, fig = plot_figure(files[key], _args(what="dp-dtheta", cylinder=cylinder, cycle=int(cs.cycles[r])))
    line = fig.axes[0].lines[0]
    pk = p[keep]  # on the 1 deg grid the +-1 deg least-squares slope is the central difference
    expected = np.concatenate([[np.nan], (pk[2:] - pk[:-2]) / 2.0, [np.nan]])
    np.testing.assert_allclose(line.get_ydata(), expected)


@pytest.mark.slow
def test_scatter_points_are_the_per_cycle_figures(files):
    """Every row of /derived/cycles, in cycle order (also the cycles load_cycles leaves out: the first,
    which the kinematics do not cover); none is flagged here, so there are no crosses."""
    rows = sorted(open_recording(files["processed4"]).iter_messages(["/derived/cycles"]),
                  key=lambda m: (m[2].cycle, m[2].cylinder))
    assert len({m[2].cycle for m in rows}) > len(load_cycles(files["processed4"]))
    _, fig = plot_figure(files["processed4"], _args(what="scatter"))
    left, right = fig.axes
    assert len(left.lines) == len(right.lines) == 4
    for c in range(4):
        mine = [b for _, _, b in rows if b.cylinder == c + 1]
        for line, x, y in ((left.lines[c], "theta_pmax_deg", "pmax_bar"),
                           (right.lines[c], "mfb50_deg", "imep_net_bar")):
            keep = np.isfinite(line.get_ydata())
            np.testing.assert_array_equal(line.get_xdata()[keep], [getattr(b, x) for b in mine])
            np.testing.assert_array_equal(line.get_ydata()[keep], [getattr(b, y) for b in mine])


@pytest.mark.slow
@pytest.mark.parametrize(("key", "rpm"), [("raw", 1000), ("raw4", 1800)])
def test_raw_speed_comes_from_the_encoder_edges(files, key, rpm):
    _, fig = plot_figure(files[key], _args())
    per_rev, fine = (ax.lines[0] for ax in fig.axes)
    assert np.mean(per_rev.get_ydata()) == pytest.approx(rpm, rel=0.01)
    assert len(fine.get_ydata()) == 4 * 360  # four revolutions, mark by mark
    assert np.mean(fine.get_ydata()) == pytest.approx(rpm, rel=0.02)


@pytest.mark.slow
@pytest.mark.parametrize("key", ["predicted", "predicted4"])
def test_reconstruction_pmax_is_the_one_predict_wrote(files, key):
    pr = read_predicted(open_recording(files[key]), files[key])
    errors = pmax_errors(pr)
    assert pr.cylinders == ((1, 2, 3, 4) if key.endswith("4") else (1, 2, 3))
    np.testing.assert_allclose(errors.pmax_pred_bar, pr.figures["pmax_bar"], rtol=1e-9)
    np.testing.assert_allclose(errors.theta_pred_deg, pr.figures["theta_pmax_deg"], atol=1e-9)


def test_the_refusal_names_every_figure_the_kind_gives(tmp_path):
    path = tmp_path / "r.mcap"
    with pytest.raises(ValueError, match=r"^--what pv: .*r\.mcap is a predicted recording, which gives "
                                         r"--what reconstruction, --what pressure, --what cycles; use one of them$"):
        choose_what("predicted", "pv", path)
    assert choose_what("processed", None, path) == "pressure"
    with pytest.raises(ValueError, match="raw tooth_wheel recording gives no figure before processing"):
        choose_what("raw", None, path, "tooth_wheel")


def test_shown_cycles_and_operating_point(tmp_path):
    cycles = np.array([2, 3, 4, 7, 8])
    assert list(shown_cycles(cycles, 3, 2, tmp_path).cycles) == [3, 4]
    assert list(shown_cycles(cycles, 8, 5, tmp_path).cycles) == [8]
    assert shown_cycles(cycles, None, 3, tmp_path).detail == "cycles 2-4"
    with pytest.raises(ValueError, match=r"--cycle 5: .* holds complete cycles 2-4, 7-8; choose one of them"):
        shown_cycles(cycles, 5, 1, tmp_path)
    assert operating_point({"test_point": {"speed_rpm": 1500.0, "load_nm": 15.0}}) == "1500 rpm, 15 Nm"
    assert operating_point({"test_point": {"mode": "coast_down"}}) == "coast-down"
    assert operating_point({}, 998.6) == "999 rpm measured"


def test_the_tutorials_pictures_are_made_by_the_figures_script():
    """Every docs/img/ picture the tutorial shows is written by docs/make_figures.sh with
    `crankpress plot`, and is a small PNG."""
    root = Path(__file__).resolve().parents[2]
    shown = set(re.findall(r"\]\(img/([\w.-]+\.png)\)", (root / "docs" / "tutorial.md").read_text()))
    script = (root / "docs" / "make_figures.sh").read_text()
    made = set(re.findall(r"^plot .* -o \$IMG/([\w.-]+\.png)$", script, re.M))
    assert len(shown) >= 5 and shown <= made
    for name in made:
        data = (root / "docs" / "img" / name).read_bytes()
        assert png_size(data) in ((800, 450), (800, 600)) and len(data) < 100_000, name


def test_a_tooth_wheel_table_shows_its_tooth_errors(tmp_path, capsys):
    """A 36-1 wheel's table (not the default 360 ppr encoder) with known tooth errors, in deg
    once they reach half a degree."""
    from crankpress.process.tooth_calibration import ToothCalibration

    nominal = np.arange(35) * 10.0
    error_deg = 0.6 * np.sin(2 * np.pi * np.arange(35) / 35)
    ToothCalibration(nominal + error_deg, 36, 1, "coast_down", source="test").save(tmp_path / "wheel.json")
    _, fig = plot_figure(tmp_path / "wheel.json", _args())
    np.testing.assert_allclose(fig.axes[0].lines[0].get_ydata(), error_deg, atol=1e-12)
    assert fig.axes[0].get_ylabel() == "tooth error, true - nominal (deg)"
    out = tmp_path / "wheel.svg"
    assert main(["plot", str(tmp_path / "wheel.json"), "-o", str(out)]) == 0
    assert "36-1 wheel" in out.read_text() and "tooth index (after the gap)" in out.read_text()
    assert main(["plot", str(tmp_path / "wheel.json"), "--what", "speed", "-o", str(tmp_path / "x.png")]) == 2
    assert "which gives --what calibration" in capsys.readouterr().err


@pytest.mark.parametrize("key", ["predicted", "predicted4"])
def test_the_cycles_figure_shows_the_error_bar_predict_wrote(files, tmp_path, key):
    """Each cylinder's band is 2 sigma of the model's validation cycles: Pmax's relative to the
    reconstructed Pmax, the angle's the same on every cycle; the SVG's legend names its source."""
    import json

    pr = read_predicted(open_recording(files[key]), files[key])
    model = files[key].with_name("m4.json" if key.endswith("4") else "m.json")
    method = pr.metadata["prediction"]["method"]  # the default model predict wrote
    sigma = json.loads(model.read_text())["provenance"]["uncertainty"]["methods"][method]
    assert sigma["cycles"] == 5 and pr.metadata["prediction"]["band"]["cycles"] == 5
    # 2 sigma of the validation cycles, exactly where the network departs from its prior no further than
    # on them, and more where it does (its gap term, model.uncertainty.gap_sigma)
    from crankpress.model import uncertainty as U
    from crankpress.model.estimator import key_of
    from crankpress.model.multi import cycle_speed_rpm, recording_load_nm
    from crankpress.model.workflow import evaluate, load_bundle
    from crankpress.process.dataset import load_cycles

    bundle, cs = load_bundle(model), load_cycles(files["processed4" if key.endswith("4") else "processed"])
    k = key_of(method)
    gap = U.prior_gap(bundle, k, cs, evaluate(bundle, cs)[1][k])
    cal = U.sigma_of(bundle.provenance, method)
    net = None if gap is None else U.gap_sigma(cal, gap, cycle_speed_rpm(cs), recording_load_nm(cs))
    rows = np.searchsorted(cs.cycles, pr.cycles)
    for fig, band, base in (("pmax_pct", pr.bands["pmax_bar"], 2 * sigma["pmax_pct"] / 100 * pr.figures["pmax_bar"]),
                            ("theta_deg", pr.bands["theta_pmax_deg"],
                             np.full(pr.bands["theta_pmax_deg"].shape, 2 * sigma["theta_deg"]))):
        none = np.ones(band.shape, bool) if net is None else net[fig][rows] == 0.0
        assert none.any() and np.allclose(band[none], base[none], rtol=1e-9, atol=0)
        assert np.all(band[~none] > base[~none])
    assert np.all(pr.bands["pmax_bar"] > 0)
    svg = tmp_path / "cycles.svg"
    assert main(["plot", str(files[key]), "--what", "cycles", "-o", str(svg)]) == 0
    assert "±2σ error bar (5 validation cycles)" in svg.read_text(encoding="utf-8")


def test_a_prediction_without_a_band_has_no_band_label():
    from crankpress.cli.plot import band_label

    assert band_label({}) == "" and band_label({"prediction": {"band": {"source": "none"}}}) == ""
    assert band_label({"prediction": {"band": {"source": "validation cycles", "cycles": 40, "sigmas": 2.0,
                                               "map_term": True}}}) == \
        "±2σ error bar (40 validation cycles + map term)"
    assert band_label({"prediction": {"band": {"source": "validation cycles", "cycles": 1, "sigmas": 2.0}}}) == \
        "±2σ error bar (1 validation cycle)"


@pytest.mark.parametrize("n_cyl", [3, 5, 6])
def test_the_cycles_figure_of_five_or_six_cylinders_keeps_its_axes_wide(n_cyl):
    """A prediction's cycles figure of a five- or six-cylinder engine with flagged cycles and its error bar,
    under a long title: the legend (its long labels) and the title fit, so the axes keep the figure's width
    (before, one legend row of six columns and the one-line title squeezed them to a third of it)."""
    from crankpress.viz import plot as V

    rng = np.random.default_rng(0)
    cycles = np.arange(1, 200)
    figures = {k: 15.0 + rng.normal(size=(len(cycles), n_cyl)) for k in V.CYCLE_FIGURES}
    flagged = rng.random((len(cycles), n_cyl)) < 0.05
    title = ("e5_mis_1400_20_p_pred.mcap: 1400 rpm, 20 Nm, 1/199 cycles outside the model's range, 199 cycles, "
             "79 cylinder-cycles flagged (x)")
    fig = V.cycles_figure(cycles, figures, list(range(1, n_cyl + 1)), title=title, source="reconstructed, RAGD",
                          bands={k: np.full(v.shape, 0.3) for k, v in figures.items()},
                          band_label="±2σ error bar (11 validation cycles)", flagged=flagged)
    fig.canvas.draw()
    for ax in fig.axes:
        assert ax.get_position().width > 0.8  # of the figure
    assert max(len(t) for t in fig.axes[0].get_title().splitlines()) <= V.TITLE_CHARS


@pytest.mark.parametrize("what", ["cycles", "reconstruction", "pressure"])
def test_a_prediction_outside_the_models_range_says_so_in_its_title(files, tmp_path, capsys, what):
    """The 3-cylinder model predicting the 4-cylinder engine: predict flags every cycle; the figures
    of that file say how many in their title (they showed a tight error bar and no hint before), a
    prediction inside the range says nothing of it."""
    out = tmp_path / "other.mcap"
    assert main(["predict", "-q", "--model", str(files["processed"].with_name("m.json")), str(files["processed4"]),
                 "-o", str(out)]) == 0
    n = open_recording(out).metadata["prediction"]["outside_validity_cycles"]
    assert n == len(read_predicted(open_recording(out), out).cycles) > 10
    for src, shown in ((out, True), (files["predicted"], False)):
        svg = tmp_path / f"{src.stem}_{what}.svg"
        assert main(["plot", str(src), "--what", what, "-o", str(svg)]) == 0
        text = svg.read_text(encoding="utf-8")
        assert (f"{n}/{n} cycles outside the model&#39;s range" in text
                or f"{n}/{n} cycles outside the model's range" in text) == shown, src


@pytest.mark.slow
def test_flagged_cycles_are_marked_in_the_per_cycle_figures_not_left_out(tmp_path):
    """A clipped recording (SATURATED on most cycles of some cylinder): load_cycles keeps only the
    cycles no cylinder clipped (3 of 19 here), but the cycles and scatter figures show every row of
    /derived/cycles, the flagged ones as crosses off the lines, and say how many; a combustion figure
    that needs a left-out neighbour names it and why."""
    clipped = SimConfig().replace(pressure_sensor={"clip_v": 1.2})  # 18 bar: Pmax ~ 18-20 bar at 20 N m
    record(SimTestBed(clipped, speed_rpm=1000, load_nm=20, cycles=20, seed=0), tmp_path / "clip.mcap",
           progress=False)
    src = tmp_path / "clip_p.mcap"
    assert main(["process", str(tmp_path / "clip.mcap"), "-o", str(src), "-q"]) == 0
    rows = [b for _, _, b in open_recording(src).iter_messages(["/derived/cycles"])]
    flagged = {(b.cycle, b.cylinder) for b in rows if b.flags}
    cs = load_cycles(src)
    assert 0 < len(cs) < len({b.cycle for b in rows}) - 5 and len(flagged) > 10  # most cycles are left out there
    _, fig = plot_figure(src, _args(what="scatter"))
    title = fig.texts[0].get_text()
    assert f"{len({b.cycle for b in rows})} cycles, {len(flagged)} cylinder-cycles flagged (x)" in title
    left = fig.axes[0]
    points = {(float(x), float(y)) for ln in left.lines for x, y in zip(ln.get_xdata(), ln.get_ydata())
              if np.isfinite(y)}
    assert points == {(b.theta_pmax_deg, b.pmax_bar) for b in rows}  # every cylinder-cycle, none twice
    crosses = {(float(x), float(y)) for ln in left.lines if ln.get_marker() == "x"
               for x, y in zip(ln.get_xdata(), ln.get_ydata()) if np.isfinite(y)}
    assert crosses == {(b.theta_pmax_deg, b.pmax_bar) for b in rows if b.flags}
    _, fig = plot_figure(src, _args(what="cycles"))
    top = fig.axes[0]
    shown = {(int(x), float(y)) for ln in top.lines for x, y in zip(ln.get_xdata(), ln.get_ydata()) if np.isfinite(y)}
    assert shown == {(b.cycle, b.pmax_bar) for b in rows}
    assert {(int(x), float(y)) for ln in top.lines if ln.get_marker() == "x"
            for x, y in zip(ln.get_xdata(), ln.get_ydata()) if np.isfinite(y)} == \
        {(b.cycle, b.pmax_bar) for b in rows if b.flags}
    kept = [int(k) for k in cs.cycles]
    lonely = next(k for k in kept if k - 1 not in kept)
    with pytest.raises(ValueError, match=rf"cycle {lonely - 1}: cylinder \d clipped .*\(SATURATED\)"):
        plot_figure(src, _args(what="heat-release", cycle=lonely))
