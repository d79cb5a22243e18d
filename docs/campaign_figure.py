"""Make docs/img/campaign_pmax_mfb50.png: a small simulated campaign read by the pandas example of
docs/batch.md ("The campaign table"), run as the document prints it.

The campaign is what ``crankpress batch`` writes: every recording processed, its per-cycle table
one partition of ``results/cycles`` (:func:`crankpress.process.cycle_table.write_partition`). Run
from the repository root: ``.venv/bin/python docs/campaign_figure.py [--work DIR] [-o PNG]``
(``sh docs/make_figures.sh`` runs it too).
"""

from __future__ import annotations

import argparse
import os
import re
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "batch.md"
#: The campaign's operating points (speed rpm, load N m) and recordings of each (seeds).
POINTS = ((1000.0, 10.0), (1500.0, 20.0), (2000.0, 35.0), (2600.0, 25.0))
SEEDS = (0, 1)
CYCLES = 24


def example_code(doc: Path = DOC) -> str:
    """The python block of the section "The campaign table" of ``doc``."""
    section = doc.read_text().split("## The campaign table", 1)[1]
    return re.findall(r"```python\n(.*?)```", section, re.S)[0]


def make_campaign(work: Path, points=POINTS, seeds=SEEDS, cycles: int = CYCLES) -> Path:
    """Record and process every (point, seed) into ``work/recordings`` and write the campaign table
    ``work/results``, as a batch does; returns the results folder."""
    from crankpress.acquire.capture import record
    from crankpress.acquire.sim.testbed import SimTestBed
    from crankpress.process.cycle_table import cycle_table, recording_key, write_partition
    from crankpress.process.offline import process_recording

    rec, results = work / "recordings", work / "results"
    for rpm, nm in points:
        for seed in seeds:
            raw = rec / f"{rpm:g}rpm_{nm:g}Nm" / f"seed{seed}.mcap"
            derived = results / raw.relative_to(rec).with_name(f"seed{seed}_processed.mcap")
            if not derived.exists():
                raw.parent.mkdir(parents=True, exist_ok=True)
                derived.parent.mkdir(parents=True, exist_ok=True)
                if not raw.exists():
                    record(SimTestBed(speed_rpm=rpm, load_nm=nm, cycles=cycles, seed=seed), raw, progress=False)
                process_recording(raw, derived, progress=False)
            key = recording_key(raw, rec)
            write_partition(cycle_table(derived, recording=key), results, key)
    return results


def run_example(work: Path) -> Path:
    """Run the document's example in ``work`` (it reads ``results/cycles``); returns the PNG it wrote."""
    import matplotlib

    matplotlib.use("Agg")
    here = Path.cwd()
    os.chdir(work)
    try:
        exec(compile(example_code(), f"{DOC}: The campaign table", "exec"), {"__name__": "__example__"})
    finally:
        os.chdir(here)
    return work / "campaign_pmax_mfb50.png"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", type=Path, default=None, help="folder of the campaign (default: a temporary one)")
    ap.add_argument("-o", "--output", type=Path, default=ROOT / "docs" / "img" / "campaign_pmax_mfb50.png")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        work = args.work or Path(tmp)
        make_campaign(work)
        png = run_example(work)
        args.output.write_bytes(png.read_bytes())
    print(f"wrote {args.output}")


if __name__ == "__main__":
    main()
