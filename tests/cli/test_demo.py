"""`crankpress demo --effort quick`: both models, the multi-condition stage's results, `--no-multi`,
and `.ci/check_demo.py` on results that agree with the study, that do not, and that lack a stage."""

import copy
import json
import math
import runpy
import subprocess
import sys
from pathlib import Path

import pytest

from crankpress.cli import build_parser, main
from crankpress.cli.demo import MULTI_EFFORT, MULTI_TEST_POINT
from crankpress.cli.study import GRID_DATA_SEED, StudySettings
from crankpress.model.workflow import METHODS

#: every test shares a demo run (~30 s)
pytestmark = pytest.mark.slow

#: How the results files name the estimators (their labels), in table order.
LABELS = tuple(k.label for k in METHODS)

ROOT = Path(__file__).resolve().parents[2]
CHECK = ROOT / ".ci" / "check_demo.py"


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    """A quick demo at one test point (the multi stage included), then the same with --no-multi."""
    d = tmp_path_factory.mktemp("demo")
    argv = ["demo", "--effort", "quick", "--points", "1000/10", "--out-dir", str(d), "-q", "--viewer", "none"]
    assert main(argv) == 0
    with_multi = json.loads((d / "results.json").read_text())
    files = sorted(p.name for p in d.iterdir())
    assert main([*argv, "--no-multi"]) == 0
    without = json.loads((d / "results.json").read_text())
    return d, with_multi, without, files


def _finite(summary, *keys):
    v = summary
    for k in keys:
        v = v[k]
    return v is not None and math.isfinite(v)


def test_no_multi_option_defaults_off():
    a = build_parser().parse_args(["demo"])
    assert a.no_multi is False
    assert build_parser().parse_args(["demo", "--no-multi"]).no_multi is True


@pytest.mark.slow
def test_multi_stage_scores_the_unseen_point_and_the_trained_points(quick):
    d, res, _, files = quick
    m = res["multi"]
    s = StudySettings()
    _, grid_cycles, test_cycles = MULTI_EFFORT["quick"]
    assert m["grid_points"] == [list(p) for p in s.grid_points]
    assert m["data_seed"] == GRID_DATA_SEED and m["seed"] == res["seed"]
    assert m["n_train"] == len(s.grid_points) * s.grid_train_per_point
    assert m["n_val"] == len(s.grid_points) * s.grid_val_per_point
    assert 1 <= m["best_epoch"] <= m["epochs"] == MULTI_EFFORT["quick"][0]
    # the recordings of the study's grid at simulator seed 0; a recording of N cycles holds N - 1 whole ones (the
    # first engine cycle starts 120 deg before the trigger)
    for rpm, nm in [*s.grid_points, MULTI_TEST_POINT]:
        n = test_cycles if (rpm, nm) == MULTI_TEST_POINT else grid_cycles
        assert f"sim_{rpm:g}rpm_{nm:g}Nm_{n}c_seed{GRID_DATA_SEED}.mcap" in files
    assert "model_multi_quick.json" in files
    assert m["recording_cycles"] == [grid_cycles - 1] * len(s.grid_points)

    unseen, *trained = m["points"]
    assert (unseen["rpm"], unseen["nm"]) == MULTI_TEST_POINT
    assert unseen["n_cycles"] == test_cycles - 1 and unseen["scope"].startswith("all cycles")
    assert [(p["rpm"], p["nm"]) for p in trained] == [tuple(p) for p in s.grid_points]
    per = s.grid_train_per_point + s.grid_val_per_point
    assert all(p["n_cycles"] == grid_cycles - 1 - per and p["scope"] == "unseen cycles of a trained point"
               for p in trained)
    for p in m["points"]:
        assert list(p["summaries"]) == list(LABELS)
        for method in LABELS:
            assert _finite(p["summaries"][method], "pmax_err_pct", "mean_abs")
            assert _finite(p["summaries"][method], "theta_err_deg", "mean_abs")
        assert _finite(p["summaries"]["RAGD"], "pmax_corr")

    # the point of the stage: between the trained points the map-trained model is far better than the
    # single-point one (trained at 1000/10 only, tens of percent off at 1500 rpm)
    single = m["single_point_model"]
    assert (single["rpm"], single["nm"]) == MULTI_TEST_POINT and single["n_cycles"] == unseen["n_cycles"]
    multi_err = unseen["summaries"]["RAGD"]["pmax_err_pct"]["mean_abs"]
    single_err = single["summaries"]["RAGD"]["pmax_err_pct"]["mean_abs"]
    assert multi_err < 10.0 and multi_err < single_err / 2, (multi_err, single_err)


def test_no_multi_skips_the_stage_and_keeps_the_single_point_results(quick):
    _, with_multi, without, _ = quick
    assert "multi" not in without
    assert without["points"] == with_multi["points"]  # the single-point model was reused, as were the files
    assert [(p["rpm"], p["nm"]) for p in without["points"]] == [(1000.0, 10.0)]


# -- .ci/check_demo.py ------------------------------------------------------------------------

def _study():
    return json.loads((ROOT / "docs" / "results.json").read_text())


def _agreeing_demo(study):
    """Demo results made from the study's own seed-0 runs: inside every range by construction."""
    def job(key, seed=0):
        return next(j for j in study["results"] if j["job"]["key"] == key and j["job"]["seed"] == seed
                    and j["job"].get("engine", "default") == "default")

    va = next(r for r in job("va")["results"] if (r["rpm"], r["nm"]) == (1000.0, 10.0))
    multi = job("multi")
    return {"effort": "normal", "seed": 0, "epochs": study["settings"]["epochs"],
            "points": [{"rpm": 1000.0, "nm": 10.0, "n_cycles": va["n_cycles"], "summaries": va["summaries"]}],
            "multi": {"grid_points": study["settings"]["grid_points"], "data_seed": 0, "seed": 0,
                      "epochs": study["settings"]["epochs"], "best_epoch": multi["best_epoch"],
                      "points": [{k: r[k] for k in ("rpm", "nm", "n_cycles", "scope", "summaries")}
                                 for r in multi["results"]]}}


def _check(tmp_path, demo):
    path = tmp_path / "results.json"
    path.write_text(json.dumps(demo))
    return subprocess.run([sys.executable, str(CHECK), str(path), str(ROOT / "docs" / "results.json")],
                          capture_output=True, text=True, timeout=60)


def _at(demo, point):
    return next(p for p in demo["multi"]["points"] if (p["rpm"], p["nm"]) == point)["summaries"]["RAGD"]


def test_check_demo_passes_on_the_studys_own_figures(tmp_path):
    out = _check(tmp_path, _agreeing_demo(_study()))
    assert out.returncode == 0, out.stdout + out.stderr
    assert "multi-condition" in out.stdout and "WORSE" not in out.stdout


@pytest.mark.parametrize("figure,worse", [(("pmax_err_pct", "mean_abs"), +1.0), (("theta_err_deg", "mean_abs"), +0.5),
                                          (("pmax_corr",), -0.02)])
def test_check_demo_fails_when_the_multi_model_leaves_the_spread(tmp_path, figure, worse):
    """A figure beyond the study's worst seed by more than the stated widening fails."""
    study = _study()
    script = runpy.run_path(str(CHECK))
    name = {"pmax_err_pct": "mean |Pmax error| %", "theta_err_deg": "mean |angle error| deg",
            "pmax_corr": "Pmax correlation"}[figure[0]]

    def get(sm):
        for k in figure:
            sm = sm[k]
        return sm

    values = [get(next(r for r in j["results"] if (r["rpm"], r["nm"]) == MULTI_TEST_POINT)["summaries"]["RAGD"])
              for j in study["results"]
              if j["job"]["key"] == "multi" and j["job"].get("engine", "default") == "default"]
    pad = script["WIDEN"] * (max(values) - min(values)) + script["MARGIN"][name]
    value = (max(values) + pad if worse > 0 else min(values) - pad) + worse
    demo = _agreeing_demo(study)
    target = _at(demo, MULTI_TEST_POINT)
    for k in figure[:-1]:
        target = target[k]
    target[figure[-1]] = value
    out = _check(tmp_path, demo)
    assert out.returncode == 1, out.stdout + out.stderr
    assert out.stdout.count("WORSE") == 1


def test_check_demo_tolerance_is_stated_and_bounded(tmp_path):
    """Just inside the widened range passes, just outside fails (mean |Pmax error|)."""
    study = _study()
    values = [next(r for r in j["results"] if (r["rpm"], r["nm"]) == MULTI_TEST_POINT)["summaries"]["RAGD"]
              ["pmax_err_pct"]["mean_abs"] for j in study["results"]
              if j["job"]["key"] == "multi" and j["job"].get("engine", "default") == "default"]
    script = runpy.run_path(str(CHECK))  # its constants (main runs only as __main__)
    hi = max(values) + script["WIDEN"] * (max(values) - min(values)) + script["MARGIN"]["mean |Pmax error| %"]
    # a tolerance, not a blank cheque: at most half the spread's width and half a percent beyond the worst seed
    assert 0 < script["WIDEN"] <= 0.5 and hi <= max(values) + 0.5 * (max(values) - min(values)) + 0.5
    for v, code in ((hi - 0.01, 0), (hi + 0.01, 1)):
        demo = _agreeing_demo(study)
        _at(demo, MULTI_TEST_POINT)["pmax_err_pct"]["mean_abs"] = v
        assert _check(tmp_path, demo).returncode == code, v


def test_check_demo_reports_but_passes_a_demo_better_than_every_seed(tmp_path):
    """One-sided: another machine's draw may beat every seed of the study; worse fails."""
    demo = _agreeing_demo(_study())
    demo["points"][0]["summaries"]["RAGD"]["pmax_err_pct"]["mean_abs"] = 0.5
    _at(demo, MULTI_TEST_POINT)["pmax_corr"] = 0.9999
    out = _check(tmp_path, demo)
    assert out.returncode == 0, out.stdout + out.stderr
    assert out.stdout.count("better than every seed") == 2
    demo["points"][0]["summaries"]["RAGD"]["pmax_err_pct"]["mean_abs"] = 9.0
    out = _check(tmp_path, demo)
    assert out.returncode == 1 and out.stdout.count("WORSE") == 1, out.stdout


@pytest.mark.parametrize("damage", ["no multi", "other cycle count", "quick effort", "no unseen point"])
def test_check_demo_refuses_results_it_cannot_compare(tmp_path, damage):
    demo = copy.deepcopy(_agreeing_demo(_study()))
    if damage == "no multi":
        del demo["multi"]
        words = "no multi-condition results"
    elif damage == "other cycle count":
        next(p for p in demo["multi"]["points"] if (p["rpm"], p["nm"]) == MULTI_TEST_POINT)["n_cycles"] = 147
        words = "not the same recording"
    elif damage == "quick effort":
        demo["effort"] = "quick"
        words = "effort 'quick'"
    else:
        demo["multi"]["points"] = [p for p in demo["multi"]["points"] if (p["rpm"], p["nm"]) != MULTI_TEST_POINT]
        words = "no result at 1500 rpm 15 Nm"
    out = _check(tmp_path, demo)
    assert out.returncode == 2, out.stdout + out.stderr
    assert words in out.stderr and "Traceback" not in out.stderr, out.stderr


def test_quick_demo_results_are_refused_by_the_check(quick, tmp_path):
    d, res, _, _ = quick
    out = _check(tmp_path, res)
    assert out.returncode == 2 and "effort 'quick'" in out.stderr


@pytest.mark.slow
def test_a_multi_model_of_an_older_demo_is_trained_anew(quick, capsys):
    """A model_multi file written before the lagged prior is not reused as if it were today's."""
    d = quick[0]
    model = d / "model_multi_quick.json"
    doc = json.loads(model.read_text())
    assert doc["provenance"]["prior"] == "lagged_inverse" and doc["format"] == "crankpress.narx/2"
    argv = ["demo", "--effort", "quick", "--points", "1000/10", "--out-dir", str(d), "-q", "--viewer", "none"]
    capsys.readouterr()
    assert main(argv) == 0
    assert "reusing" in capsys.readouterr().out  # today's model is reused
    doc["provenance"]["prior"] = "none"
    model.write_text(json.dumps(doc))
    assert main(argv) == 0
    assert "(an older demo): training anew" in capsys.readouterr().out
    assert json.loads(model.read_text())["provenance"]["prior"] == "lagged_inverse"
