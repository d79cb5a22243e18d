"""The format document carries the schemas the code writes, and the example in it runs."""

import re
from pathlib import Path

import numpy as np

from crankpress.recording import blocks as B
from crankpress.recording.recorder import Recorder
from crankpress.recording.schema import proto_text

DOC = Path(__file__).resolve().parents[1] / "docs" / "recording-format.md"


def test_doc_has_current_schema():
    assert proto_text().strip() in DOC.read_text()


def test_doc_reader_example_runs(tmp_path, monkeypatch):
    ticks = np.arange(10, dtype=np.uint32) * 13333
    with Recorder(tmp_path / "run.mcap") as rec:
        rec.write(B.CounterBlock("deg", B.CounterKind.EDGE_TIMESTAMP, 80e6, 32, 0, ticks, 0.0))
    code = re.findall(r"```python\n(.*?)```", DOC.read_text(), re.S)[-1]
    monkeypatch.chdir(tmp_path)
    scope = {}
    exec(code, scope)
    assert np.array_equal(scope["ticks"], ticks)
