"""Figures of docs/importing.md's walk-through against the simulator's truth: the foreign
engine's TDMS file with and without its engine description, and the single-cylinder 60-2
scope export (the numbers of the issue-15 acceptance; the tests assert the limits).

    python bench/accuracy_own_data.py
"""

from __future__ import annotations

import contextlib
import io
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from helpers.own_data_files import bed3_tdms, doc_files, scope_txt, without_engine  # noqa: E402

from crankpress.cli import main  # noqa: E402
from crankpress.recording import blocks as B  # noqa: E402
from crankpress.recording.reader import open_recording  # noqa: E402


def _pairs(path, truth, shift_s=0.0):
    """(metric, truth) of the same cylinder and firing TDC time."""
    metrics = [b for b in open_recording(path).blocks("/derived/cycles") if isinstance(b, B.CycleMetrics)]
    return [(m, t) for m in metrics for t in truth
            if t.cylinder == m.cylinder and abs(t.time_s - shift_s - m.time_s) < 2e-3]


def _quiet(*argv):
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        return main(list(argv))


def _row(label, pairs):
    imep = 100 * np.mean([m.imep_net_bar / t.imep_net_bar - 1 for m, t in pairs])
    pmax = 100 * np.mean([m.pmax_bar / t.pmax_bar - 1 for m, t in pairs])
    angle = np.mean([m.theta_pmax_deg - t.theta_pmax_deg for m, t in pairs])
    print(f"  {label:<36} {len(pairs):>4} {imep:+9.3f} % {pmax:+9.3f} % {angle:+9.3f} deg")


def main_() -> None:
    maps = doc_files()
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        truth, t0 = bed3_tdms(d / "bed3.tdms")
        print("1. bed3.tdms (999 cc, index 1.35 deg after TDC), mean error against the truth:")
        print(f"  {'':<36} {'n':>4} {'net IMEP':>11} {'Pmax':>11} {'angle of Pmax':>13}")
        for tag, text in (("with the [engine] table", maps["bed3.toml"]),
                          ("without it", without_engine(maps["bed3.toml"]))):
            (d / "m.toml").write_text(text)
            for f in ("r.mcap", "p.mcap"):
                (d / f).unlink(missing_ok=True)
            _quiet("import", str(d / "bed3.tdms"), "--map", str(d / "m.toml"), "-o", str(d / "r.mcap"), "-q")
            _quiet("process", str(d / "r.mcap"), "-o", str(d / "p.mcap"), "-q")
            pairs = _pairs(d / "p.mcap", truth, t0)
            for c in sorted({m.cylinder for m, _ in pairs}):
                _row(f"{tag}, cylinder {c}", [(m, t) for m, t in pairs if m.cylinder == c])
        truth = scope_txt(d / "scope.txt")
        (d / "scope.toml").write_text(maps["scope.toml"])
        _quiet("import", str(d / "scope.txt"), "--map", str(d / "scope.toml"), "-o", str(d / "s.mcap"), "-q")
        _quiet("process", str(d / "s.mcap"), "-o", str(d / "sp.mcap"), "-q")
        teeth = open_recording(d / "s.mcap").blocks("/raw/teeth/crank")
        excluded = [b for _, _, b in open_recording(d / "sp.mcap").iter_messages(["/events"])
                    if b.kind == "excluded_revolution"]
        print(f"3. scope.txt: wheel {teeth[0].teeth}-{teeth[0].missing} detected, "
              f"{sum(len(b) for b in teeth) // (teeth[0].teeth - teeth[0].missing)} revolutions, "
              f"{len(excluded)} excluded")
        _row("single cylinder", _pairs(d / "sp.mcap", truth))


if __name__ == "__main__":
    main_()
