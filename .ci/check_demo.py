"""After `make demo`: its figures must be no worse than the seed-to-seed spread of docs/results.md.

Two checks of recordings/demo/results.json against what `crankpress study` measured
(docs/results.json); the demo must have run with effort "normal" (the study's epochs).

1. The single-point model: RAGD velocity + acceleration at its training point (1000 rpm
   10 Nm, unseen cycles) against the study's rows "va" (six seeds).
2. The multi-condition model (the demo's "multi" section; `crankpress demo --no-multi`
   leaves it out, and then this check fails): RAGD at the unseen 1500 rpm 15 Nm (every
   cycle of a recording it never trained on) against the weight seeds of the study's
   "multi" jobs of the default engine at that point. The demo trains the study's "multi"
   job on the study's recordings (simulator seed 0, 400 cycles per point) with its --seed
   as the weight seed, so on the machine that ran the study it repeats the study's seed-0
   figures exactly.

On another CPU the processed data differ at rounding level (numpy's SIMD `exp`, `sin`
differ per CPU, ~1e-10) and RAGD's 1000-epoch recursion amplifies that into another
trajectory, as another weight seed would: the demo is then one more draw from the seed
distribution. So the check is one-sided, a regression check: every error figure at most
the study's worst seed, the correlation at least its lowest, each limit widened by WIDEN
(25 %) of the spread's width plus MARGIN (0.25 % of Pmax, 0.1 deg, 0.005 of correlation),
since a few seeds give a narrow range. A figure better than every seed is reported, not
failed. A broken model still fails: the single-point model at 1500/15 is off by tens of
percent, the average cycle by 7 %.

Usage: python .ci/check_demo.py [DEMO_RESULTS_JSON [STUDY_RESULTS_JSON]] (defaults:
recordings/demo/results.json and docs/results.json of this repository). Exits 1 when a
figure is worse than allowed, 2 (with a message) when the results cannot be compared.
"""

import json
import math
import sys
from pathlib import Path

root = Path(__file__).resolve().parents[1]
#: Widening of the study's range: this fraction of its width ...
WIDEN = 0.25
#: ... plus these absolute margins (mean |Pmax error| %, mean |angle error| deg, correlation).
MARGIN = {"mean |Pmax error| %": 0.25, "mean |angle error| deg": 0.1, "Pmax correlation": 0.005}
SINGLE_POINT = (1000.0, 10.0)
MULTI_POINT = (1500.0, 15.0)
#: name -> (figure of a summary, higher is better)
FIGURES = {
    "mean |Pmax error| %": lambda s: s["pmax_err_pct"]["mean_abs"],
    "mean |angle error| deg": lambda s: s["theta_err_deg"]["mean_abs"],
    "Pmax correlation": lambda s: s["pmax_corr"],
}


def fail(message: str):
    print(f"check_demo: {message}", file=sys.stderr)
    sys.exit(2)


def load(path: Path, what: str) -> dict:
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        fail(f"{path} does not exist: {what}")
    except ValueError as exc:
        fail(f"{path} is not JSON ({exc})")


def at(points, point, where: str) -> dict:
    for p in points:
        if (float(p["rpm"]), float(p["nm"])) == point:
            return p
    fail(f"{where} has no result at {point[0]:g} rpm {point[1]:g} Nm")


def compare(title: str, got: dict, rows: list, note=None) -> bool:
    """Print the figures of ``got`` against the range over ``rows`` (summaries); True when none
    is worse than the widened limit (errors: above the worst seed; correlation: below the lowest)."""
    ok = True
    print(title)
    for name, f in FIGURES.items():
        values = [f(r) for r in rows]
        lo, hi, v = min(values), max(values), f(got)
        pad = WIDEN * (hi - lo) + MARGIN[name]
        higher_better = name == "Pmax correlation"
        limit = lo - pad if higher_better else hi + pad
        finite = v is not None and math.isfinite(v)
        good = finite and (v >= limit - 1e-9 if higher_better else v <= limit + 1e-9)
        better = finite and (v > hi if higher_better else v < lo)
        ok &= good
        verdict = "WORSE" if not good else ("ok, better than every seed" if better else "ok")
        extra = f"   ({note(name)})" if note else ""
        print(f"  {name:<24} demo {v:8.3f}   study {lo:.3f} .. {hi:.3f}   limit {'>=' if higher_better else '<='} "
              f"{limit:.3f}   {verdict}{extra}")
    return ok


def main(argv) -> int:
    demo_path = Path(argv[0]) if argv else root / "recordings" / "demo" / "results.json"
    study_path = Path(argv[1]) if len(argv) > 1 else root / "docs" / "results.json"
    demo = load(demo_path, "run `make demo` (or `crankpress demo`) first")
    study = load(study_path, "the study's raw numbers (`crankpress study` writes them)")
    if demo.get("effort") != "normal":
        fail(f"demo ran with effort {demo.get('effort')!r}; the study's spread is for 'normal'")

    # 1. the single-point model at its training point
    got = at(demo.get("points", []), SINGLE_POINT, f"{demo_path} (the single-point model)")["summaries"]["RAGD"]
    rows = [r["summaries"]["RAGD"] for j in study["results"] if j["job"]["key"] == "va"
            for r in j["results"] if (r["rpm"], r["nm"]) == SINGLE_POINT]
    if not rows:
        fail(f"{study_path} has no 'va' rows at 1000 rpm 10 Nm")
    ok = compare(f"demo vs docs/results.md ({len(rows)} seeds), RAGD velocity + acceleration at 1000 rpm 10 Nm "
                 f"(limits widened by {WIDEN:.0%} of the range + margin):", got, rows)

    # 2. the multi-condition model at the unseen point inside its range
    multi = demo.get("multi")
    if not multi:
        fail(f"{demo_path} has no multi-condition results (\"multi\"): the demo ran with --no-multi or before "
             "it trained one; run `make demo` without --no-multi")
    jobs = [j for j in study["results"]
            if j["job"]["key"] == "multi" and j["job"].get("engine", "default") == "default"]
    if not jobs:
        fail(f"{study_path} has no 'multi' jobs")
    s = study["settings"]
    if [list(map(float, p)) for p in multi.get("grid_points", [])] != [list(map(float, p)) for p in s["grid_points"]]:
        fail(f"the demo's multi-condition model was trained at {multi.get('grid_points')}, the study's at "
             f"{s['grid_points']}")
    if multi.get("epochs") != s["epochs"]:
        fail(f"the demo's multi-condition model ran {multi.get('epochs')} epochs, the study's {s['epochs']}")
    mine = at(multi["points"], MULTI_POINT, f"{demo_path} (\"multi\")")
    theirs = [(j["job"]["seed"], at(j["results"], MULTI_POINT, f"{study_path} (multi seed {j['job']['seed']})"))
              for j in jobs]
    counts = {r["n_cycles"] for _, r in theirs}
    if counts != {mine["n_cycles"]}:
        fail(f"the demo scored {mine['n_cycles']} cycles at 1500 rpm 15 Nm, the study {sorted(counts)}: "
             "not the same recording")
    same_seed = dict(theirs).get(multi.get("seed"))

    def note(name):
        return "" if same_seed is None else \
            f"study weight seed {multi['seed']}: {FIGURES[name](same_seed['summaries']['RAGD']):.3f}"

    ok &= compare(f"demo vs docs/results.md (weight seeds {', '.join(str(sd) for sd, _ in theirs)}), multi-condition "
                  f"RAGD (trained at {' '.join(f'{r:g}/{n:g}' for r, n in s['grid_points'])}) at unseen "
                  f"1500 rpm 15 Nm, {mine['n_cycles']} cycles (limits widened by {WIDEN:.0%} of the range + margin):",
                  mine["summaries"]["RAGD"], [r["summaries"]["RAGD"] for _, r in theirs],
                  note if same_seed is not None else None)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
