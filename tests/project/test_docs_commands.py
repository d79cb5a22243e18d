"""Every `crankpress ...` command of the walk-through of docs/importing.md runs as written.

The commands are taken from the document's ``sh`` code blocks and run in order in a fresh
working folder, on stand-ins for its four recordings made from the simulator. The README's
tour and the tutorial are run, once each, by tests/test_newcomer.py.
"""

import re
import shlex
import subprocess
import sys

import pytest
from helpers.doc_commands import ROOT, commands


def run(cmd: str, cwd) -> subprocess.CompletedProcess:
    args = shlex.split(cmd)
    return subprocess.run([sys.executable, "-m", "crankpress", *args[1:]], cwd=cwd, capture_output=True,
                          text=True, timeout=900)


@pytest.mark.slow
def test_importing_walkthrough_runs(tmp_path):
    """docs/importing.md's walk-through: its mappings (written from the document itself) and
    commands, on stand-ins for the four recordings made from the simulator."""
    from helpers.own_data_files import BED3_INDEX_DEG, make_walkthrough_files

    if sys.version_info >= (3, 11):
        import tomllib
    else:  # pragma: no cover
        import tomli as tomllib

    cmds = commands(ROOT / "docs" / "importing.md")
    assert len(cmds) >= 9
    make_walkthrough_files(tmp_path / "recordings")
    for cmd in cmds:
        out = run(cmd, tmp_path)
        assert out.returncode == 0, f"docs/importing.md: `{cmd}` failed:\n{out.stdout[-1500:]}\n{out.stderr[-3000:]}"
        if cmd.startswith("crankpress process recordings/bed3.mcap -o"):
            assert "no engine description" not in out.stderr
        if cmd.startswith("crankpress import recordings/short.csv"):  # the quantised time column's rate
            assert "72000.000" in out.stdout and "is printed to 1e-06 s" in out.stdout, out.stdout
        if cmd.startswith("crankpress process recordings/short.mcap"):  # the short capture keeps its cycle
            kept = re.search(r"CycleMetrics\s+(\d+)", out.stdout)
            assert kept and int(kept.group(1)) >= 1, out.stdout
        if cmd.startswith("crankpress process recordings/logic.mcap"):  # the edge list's cam fixed the phase
            assert "cycle phase from the cam: its edge at 100.0 deg" in out.stdout, out.stdout
            assert " excluded, e.g. revolution" not in out.stdout, out.stdout
    found = tomllib.loads((tmp_path / "recordings" / "bed3_engine_tdc.toml").read_text())["engine"]["tdc_offset_deg"]
    assert abs(found - BED3_INDEX_DEG) < 0.1, found
    fired = tomllib.loads((tmp_path / "recordings" / "bed3_engine_fired.toml").read_text())["engine"]["tdc_offset_deg"]
    assert abs(fired - BED3_INDEX_DEG) < 0.5, fired  # step 2b: from the fired cycles
