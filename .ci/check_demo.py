"""After `make demo`: its figures must fall within the seed-to-seed spread of docs/results.md.

Compares the RAGD velocity + acceleration model at the training point (1000 rpm 10 Nm,
unseen cycles) of recordings/demo/results.json with the range over seeds that
`crankpress study` measured (docs/results.json, rows "va"). Exits non-zero when outside.
"""

import json
import sys
from pathlib import Path

root = Path(__file__).resolve().parents[1]
demo = json.loads((root / "recordings" / "demo" / "results.json").read_text())
study = json.loads((root / "docs" / "results.json").read_text())
if demo.get("effort") != "normal":
    sys.exit(f"demo ran with effort {demo.get('effort')!r}; the study's spread is for 'normal'")
point = next(p for p in demo["points"] if (p["rpm"], p["nm"]) == (1000.0, 10.0))
got = point["summaries"]["RAGD"]
rows = [r for j in study["results"] if j["job"]["key"] == "va"
        for r in j["results"] if (r["rpm"], r["nm"]) == (1000.0, 10.0)]
figures = {
    "mean |Pmax error| %": lambda s: s["pmax_err_pct"]["mean_abs"],
    "mean |angle error| deg": lambda s: s["theta_err_deg"]["mean_abs"],
    "Pmax correlation": lambda s: s["pmax_corr"],
}
ok = True
print(f"demo vs docs/results.md ({len(rows)} seeds), RAGD velocity + acceleration at 1000 rpm 10 Nm:")
for name, f in figures.items():
    values = [f(r["summaries"]["RAGD"]) for r in rows]
    lo, hi, v = min(values), max(values), f(got)
    inside = lo - 1e-9 <= v <= hi + 1e-9
    ok &= inside
    print(f"  {name:<24} demo {v:8.3f}   study {lo:.3f} .. {hi:.3f}   {'ok' if inside else 'OUTSIDE'}")
sys.exit(0 if ok else 1)
