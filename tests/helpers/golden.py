"""Make the golden recording and its expectations (run once per format version; never in CI).

    python tests/helpers/golden.py recordings/golden/sim_v1.mcap

The expectations (message counts, SHA-256 of every topic's decoded arrays and fields)
are what `tests/recording/test_golden.py` checks every later crankpress against.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import sys
from pathlib import Path

import numpy as np


def digest(recording, fields: dict | None = None) -> dict:
    """Per topic: message count and a SHA-256 over the decoded fields of every block.

    ``fields`` (topic -> field names) restricts the hash to the fields a format version
    had, so blocks that gain fields later still hash the same.
    """
    out: dict = {}
    hashes: dict = {}
    for topic, log_time, block in recording.iter_messages():
        names = (fields or {}).get(topic) or [f.name for f in dataclasses.fields(block)]
        entry = out.setdefault(topic, {"message": type(block).__name__, "count": 0, "fields": names})
        entry["count"] += 1
        h = hashes.setdefault(topic, hashlib.sha256())
        h.update(str(log_time).encode())
        for name in names:
            v = getattr(block, name)
            if isinstance(v, np.ndarray):
                h.update(v.dtype.str.encode() + str(v.shape).encode() + v.tobytes())
            elif isinstance(v, tuple):
                h.update(repr([dataclasses.astuple(x) for x in v]).encode())
            else:
                h.update(repr(v.value if hasattr(v, "value") else v).encode())
    for topic, h in hashes.items():
        out[topic]["sha256"] = h.hexdigest()
    return out


def main(path: str) -> None:
    from crankpress.acquire.capture import record
    from crankpress.acquire.sim.config import SimConfig
    from crankpress.acquire.sim.testbed import SimTestBed
    from crankpress.recording.reader import open_recording

    cfg = SimConfig().replace(adc={"sample_rate_hz": 20e3})
    record(SimTestBed(cfg, speed_rpm=1000, load_nm=10, cycles=6, seed=11), path, progress=False)
    rec = open_recording(path)
    expect = {
        "format_version": rec.format_version,
        "metadata_sections": sorted(rec.metadata),
        "test_point": rec.metadata["test_point"],
        "topics": digest(rec),
    }
    Path(path).with_suffix(".json").write_text(json.dumps(expect, indent=1, sort_keys=True))
    print(f"wrote {path} ({Path(path).stat().st_size} bytes) and its .json")


if __name__ == "__main__":
    main(sys.argv[1])
