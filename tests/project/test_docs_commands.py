"""Every `crankpress ...` command in the README, docs/tutorial.md and the walk-through of
docs/importing.md runs as written.

The commands are taken from the documents' ``sh`` code blocks and run in order in a
fresh working folder (``make demo`` / ``make test`` are what .ci/run runs). Input files
that stand for the user's own data (a TDMS file, a CAN log, a crashed recording) are made
first from the simulator.
"""

import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def commands(doc: Path) -> list[str]:
    """`crankpress` lines of the sh code blocks of a markdown file (comments stripped)."""
    out = []
    for block in re.findall(r"```sh\n(.*?)```", doc.read_text(), re.S):
        for line in block.splitlines():
            line = line.split("#", 1)[0].strip()
            if line.startswith("crankpress "):
                out.append(line)
    return out


def run(cmd: str, cwd: Path) -> subprocess.CompletedProcess:
    args = shlex.split(cmd)
    return subprocess.run([sys.executable, "-m", "crankpress", *args[1:]], cwd=cwd, capture_output=True,
                          text=True, timeout=900)


def make_user_files(work: Path) -> None:
    """Stand-ins for data a user brings: TDMS + map, a CAN log, a crashed recording."""
    import can
    from helpers.can_logs import ecu
    from helpers.tdms import _write_tdms

    from crankpress.acquire.capture import record
    from crankpress.acquire.sim.config import SimConfig
    from crankpress.acquire.sim.testbed import SimTestBed
    from crankpress.recording.reader import open_recording

    rec_dir = work / "recordings"
    rec_dir.mkdir(exist_ok=True)
    src = rec_dir / "_tdms_source.mcap"
    record(SimTestBed(SimConfig().replace(adc={"sample_rate_hz": 20e3}), cycles=6, seed=1), src, progress=False)
    _write_tdms(rec_dir / "bed_run.tdms", open_recording(src))
    tutorial = (ROOT / "docs" / "tutorial.md").read_text()
    (rec_dir / "bed_map.toml").write_text(re.search(r"```toml\n(.*?)```", tutorial, re.S).group(1))
    writer = can.BLFWriter(str(rec_dir / "vehicle.blf"))
    for m in ecu(False).frames():
        writer.on_message_received(m)
    writer.stop()
    full = rec_dir / "_full.mcap"
    record(SimTestBed(cycles=30, seed=2), full, progress=False)
    data = full.read_bytes()
    (rec_dir / "crashed.mcap").write_bytes(data[: len(data) * 2 // 3])


@pytest.mark.parametrize("doc", ["README.md", "docs/tutorial.md"])
@pytest.mark.slow
def test_documented_commands_run(tmp_path, doc):
    cmds = commands(ROOT / doc)
    assert len(cmds) >= (6 if doc == "README.md" else 14)
    make_user_files(tmp_path)
    for cmd in cmds:
        out = run(cmd, tmp_path)
        assert out.returncode == 0, f"{doc}: `{cmd}` failed:\n{out.stdout[-1500:]}\n{out.stderr[-3000:]}"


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
