"""`crankpress study --quick`: the study runs end to end and its report has every row and method."""

import json
import math
import re

import pytest

from crankpress.cli import main
from crankpress.model.workflow import METHODS
from crankpress.study import KEY_ROWS, MULTI, ROWS, StudySettings, plan, recording_points


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    d = tmp_path_factory.mktemp("study")
    out = d / "results.md"
    assert main(["study", "--quick", "-q", "--jobs", "1", "-o", str(out), "--work-dir", str(d / "rec")]) == 0
    return d, out.read_text(), json.loads(out.with_suffix(".json").read_text())


def _table_rows(text, heading):
    """Rows (lists of cells) of the first table after ``heading``."""
    part = text.split(heading, 1)[1]
    rows = []
    for line in part.splitlines()[1:]:
        if line.startswith("## "):
            break
        if line.startswith("|") and not line.startswith("|---"):
            rows.append([c.strip() for c in line.strip("|").split("|")])
        elif rows and not line.strip():
            break
    return rows[1:]  # without the header


def test_report_has_every_row_and_method(report):
    _, text, _ = report
    assert "QUICK MODE" in text
    rows = _table_rows(text, "## Summary")
    labels = {r[0] for r in rows}
    assert labels == {v[0] for v in ROWS.values()} | {MULTI[1]}
    s = StudySettings.quick_settings()
    for _key, (label, _, _) in ROWS.items():
        points = {r[2] for r in rows if r[0] == label}
        assert points == {f"{p[0]:g} rpm {p[1]:g} Nm" for p in s.test_points}
    assert {r[2] for r in rows if r[0] == MULTI[1]} == \
        {f"{p[0]:g} rpm {p[1]:g} Nm" for p in (*s.grid_test_points, *s.grid_points)}
    for r in rows:  # four methods beside each other, RAGD figures finite
        assert len(r) == 4 + len(METHODS)
        ragd = [float(x) for x in r[4].split(" / ") if x != "-"]
        assert len(ragd) >= 2 and all(math.isfinite(v) for v in ragd)
    for m in METHODS:
        assert f"| {m} |" in text
    for heading in ("## Acceptance", "## Seed-to-seed spread", "## The paper's figures", "## Settings"):
        assert heading in text
    assert "33.6" in text  # the paper's 1500 rpm figure is quoted


def test_full_tables_are_finite(report):
    _, text, _ = report
    full = text.split("## Full tables", 1)[1].split("## Seed-to-seed", 1)[0]
    n = 0
    for line in full.splitlines():
        cells = [c.strip() for c in line.strip("|").split("|")]
        if cells and cells[0] in METHODS:
            n += 1
            nums = [float(c) for c in cells[1:] if c != "-"]
            assert len(nums) >= 7 and all(math.isfinite(v) for v in nums)
    assert n == len(METHODS) * sum(len(j.tests) for j in plan(StudySettings.quick_settings()) if j.seed == 0)


def test_seed_spread_and_raw_numbers(report):
    d, text, raw = report
    s = StudySettings.quick_settings()
    spread = _table_rows(text, "## Seed-to-seed spread")
    assert len(spread) == len(KEY_ROWS) * len(METHODS)
    assert re.search(r"\d+\.\d+ \(\d+\.\d+ \.\. \d+\.\d+\)", text)
    assert len(raw["results"]) == len(plan(s))
    assert all(r["stability"]["all_finite"] for r in raw["results"])
    # recordings are reused, never overwritten
    files = sorted((d / "rec").glob("*.mcap"))
    assert len(files) == 1 + 2 * len(recording_points(s))
    mtimes = [f.stat().st_mtime_ns for f in files]
    from crankpress.study import prepare_recordings

    prepare_recordings(StudySettings.quick_settings(work_dir=str(d / "rec")))
    assert [f.stat().st_mtime_ns for f in files] == mtimes
