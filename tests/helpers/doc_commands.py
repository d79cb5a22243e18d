"""The commands of the documents' ``sh`` code blocks, and stand-ins for the data a user brings.

Used by tests/test_newcomer.py (the README's tour and the tutorial) and
tests/project/test_docs_commands.py (the walk-through of docs/importing.md).
"""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def commands(doc: Path) -> list[str]:
    """The ``crankpress`` commands of the ``sh`` code blocks of a markdown file, in order: a line
    ending in a backslash goes on on the next one, a ``#`` comment is stripped."""
    out = []
    for block in re.findall(r"```sh\n(.*?)```", doc.read_text(), re.S):
        for line in re.sub(r"\\\n\s*", "", block).splitlines():
            line = line.split("#", 1)[0].strip()
            if line.startswith("crankpress "):
                out.append(line)
    return out


def make_user_files(work: Path) -> None:
    """Stand-ins for the data a user brings to the tutorial's section 6: a TDMS file with its
    mapping (the tutorial's own ``toml`` block) and a CAN log of an ECU's tooth times."""
    import can

    from crankpress.acquire.capture import record
    from crankpress.acquire.sim.config import SimConfig
    from crankpress.acquire.sim.testbed import SimTestBed
    from crankpress.recording.reader import open_recording
    from helpers.can_logs import ecu
    from helpers.tdms import _write_tdms

    rec_dir = work / "recordings"
    rec_dir.mkdir(exist_ok=True)
    src = work / "_tdms_source.mcap"
    record(SimTestBed(SimConfig().replace(adc={"sample_rate_hz": 20e3}), cycles=6, seed=1), src, progress=False)
    _write_tdms(rec_dir / "bed_run.tdms", open_recording(src))
    src.unlink()
    tutorial = (ROOT / "docs" / "tutorial.md").read_text()
    (rec_dir / "bed_map.toml").write_text(re.search(r"```toml\n(.*?)```", tutorial, re.S).group(1))
    writer = can.BLFWriter(str(rec_dir / "vehicle.blf"))
    for m in ecu(False).frames():
        writer.on_message_received(m)
    writer.stop()
