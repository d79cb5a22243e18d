"""The code examples of docs/architecture.md ("Where a change goes") run as written."""

import argparse
import re
from pathlib import Path

import numpy as np

from crankpress.recording.reader import open_recording

ROOT = Path(__file__).resolve().parents[2]
GOLDEN = ROOT / "recordings" / "golden" / "sim_v1.mcap"


def _examples() -> list[str]:
    return re.findall(r"```python\n(.*?)```", (ROOT / "docs" / "architecture.md").read_text(), re.S)


def _namespace_defining(name: str) -> dict:
    (code,) = [c for c in _examples() if f"def {name}" in c]
    ns: dict = {}
    exec(compile(code, f"docs/architecture.md:{name}", "exec"), ns)
    return ns


def test_the_command_example_registers_and_runs(capsys):
    ns = _namespace_defining("add_topics")
    parser = argparse.ArgumentParser(prog="crankpress")
    sub = parser.add_subparsers()
    for add in ns["COMMANDS"]:
        add(sub)
    args = parser.parse_args(["topics", str(GOLDEN)])
    assert args.func(args) == 0
    lines = capsys.readouterr().out.splitlines()
    topics = open_recording(GOLDEN).topics()
    assert len(lines) == len(topics) > 3
    assert lines[0].split()[:2] == [topics[0].topic, str(topics[0].count)]


class _Cycles:
    def __init__(self, theta_deg, merged_bar):
        self.theta_deg, self.merged_bar = theta_deg, merged_bar


def test_the_metric_example_against_a_closed_form():
    f = _namespace_defining("peak_rise_rate_bar_deg")["peak_rise_rate_bar_deg"]
    step = 0.5
    theta = np.tile(np.arange(-120.0, 600.0, step), (3, 1))
    amplitude = np.array([[20.0], [40.0], [60.0]])
    p = 1.0 + amplitude * np.exp(-(((theta - 10.0) / 20.0) ** 2))
    got = f(_Cycles(theta, p))
    # d/dtheta of A exp(-(x/s)^2) peaks at x = -s/sqrt(2): A sqrt(2/e) / s
    exact = amplitude[:, 0] * np.sqrt(2 / np.e) / 20.0
    np.testing.assert_allclose(got, exact, rtol=2e-3)
