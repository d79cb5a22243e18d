"""`info` of a raw tooth-wheel recording that states no speed (a CAN log, an imported pickup
signal) shows the speed measured from its teeth, as revolutions per time."""

from __future__ import annotations

import numpy as np
import pytest

from crankpress.acquire.sampled_edges import tooth_block
from crankpress.cli import main
from crankpress.process.offline import measured_speed_rpm
from crankpress.recording.reader import open_recording
from crankpress.recording.recorder import Recorder
from crankpress.wheel import Wheel


def _teeth_recording(path, wheel: Wheel, rpm: float, revs: int, *, lost=(), bits=24, block=97):
    """Tooth edges of ``wheel`` turning at ``rpm`` with a once-per-revolution ripple of 20 % (every
    whole revolution takes 60 / rpm s), timer ticks of ``bits`` bits (they wrap), the teeth
    ``lost`` left out, written as a recording whose test point states no speed."""
    tooth_deg = wheel.tooth_deg
    k = np.arange(revs * tooth_deg.size)
    angle = np.deg2rad(360.0 * (k // tooth_deg.size) + tooth_deg[k % tooth_deg.size] + 3.0)
    # theta(t) = w t + a sin(w t): solved for t by Newton; one revolution always 60 / rpm s
    w, a = rpm * np.pi / 30.0, 0.2
    x = angle.copy()
    for _ in range(50):
        x -= (x + a * np.sin(x) - angle) / (1 + a * np.cos(x))
    t_s = x / w
    event = wheel.sync_tables.event[k % tooth_deg.size]
    keep = np.setdiff1d(np.arange(k.size), lost)
    with Recorder(path, metadata={"test_point": {"mode": "test_point"}}) as rec:
        for run in np.split(keep, np.nonzero(np.diff(keep) != 1)[0] + 1):
            for i in range(0, run.size, block):
                r = run[i:i + block]
                rec.write(tooth_block(t_s[r], event[r], timer_hz=10e6, bits=bits, first_tooth=int(r[0]),
                                      wheel=wheel), topic="/raw/teeth/crank")


@pytest.mark.parametrize("pattern, rpm, lost", [("60-2", 1000.0, ()), ("36-1", 3100.0, (500, 501)),
                                                 ("36-2-2-2", 750.0, (40,))])
def test_info_measures_the_speed_of_a_tooth_wheel_recording(tmp_path, capsys, pattern, rpm, lost):
    path = tmp_path / "teeth.mcap"
    _teeth_recording(path, Wheel.from_pattern(pattern), rpm, revs=40, lost=lost)
    speed = measured_speed_rpm(open_recording(path))
    assert speed == pytest.approx(rpm, rel=1e-5)
    assert main(["info", str(path)]) == 0
    out = capsys.readouterr().out
    assert f"speed_rpm={speed:.1f} (measured: revolutions per time)" in out, out


def test_under_one_revolution_of_teeth_gives_no_speed(tmp_path):
    path = tmp_path / "teeth.mcap"
    _teeth_recording(path, Wheel.from_pattern("60-2"), 1000.0, revs=1)
    assert measured_speed_rpm(open_recording(path)) is None
