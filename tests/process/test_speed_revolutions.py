"""Speed as revolutions per time (what a test bed means), against the simulator's truth on
uneven rotation; the mean of omega over angle samples, kept under its own name, is biased."""

from __future__ import annotations

import numpy as np
import pytest

from crankpress.acquire.capture import record
from crankpress.acquire.sim.config import SimConfig
from crankpress.acquire.sim.testbed import SimTestBed
from crankpress.cli import main
from crankpress.cli.viewer import shown_metadata
from crankpress.conventions import revolutions_per_time_rpm, speed_over_angle_rpm
from crankpress.process.dataset import load_cycles
from crankpress.process.offline import mean_omega_over_angle_rpm, measured_speed_rpm
from crankpress.recording import blocks as B
from crankpress.recording.reader import open_recording

#: (label, simulator overrides, speed rpm, load N m): a single cylinder on a light flywheel at
#: 400 rpm turns unevenly like a cranking engine (omega +-27 % RMS over the cycle); the
#: default three-cylinder engine at a steady 1400 rpm.
CASES = [
    ("cranking-like", {"engine": {"n_cylinders": 1, "firing_tdc_deg": (0.0,)}, "crank_train": {"j0_kg_m2": 0.05},
                       "adc": {"channels": ("p_cyl1", "p_man")}}, 400.0, 5.0),
    ("steady", {}, 1400.0, 15.0),
]


def _truth_rpm(raw, derived) -> float:
    """Revolutions per time of the simulator's crank over the angles the derived kinematics cover."""
    tk = raw.blocks("/truth/kinematics")
    theta = np.concatenate([b.theta0_deg + b.step_deg * np.arange(len(b)) for b in tk])
    t = np.concatenate([b.t_s for b in tk])
    segs: dict = {}
    for b in derived.blocks("/derived/kinematics"):
        a0 = b.first_index * b.step_deg + b.frame_offset_deg
        a1 = (b.first_index + len(b) - 1) * b.step_deg + b.frame_offset_deg
        segs.setdefault(b.segment, [a0, a1])[1] = a1
    angle = sum(a1 - a0 for a0, a1 in segs.values())
    time = sum(np.interp(a1, theta, t) - np.interp(a0, theta, t) for a0, a1 in segs.values())
    return revolutions_per_time_rpm(angle, time)


@pytest.mark.slow
@pytest.mark.parametrize("label, overrides, rpm, load", CASES, ids=[c[0] for c in CASES])
def test_speed_is_revolutions_per_time(tmp_path, label, overrides, rpm, load):
    record(SimTestBed(SimConfig().replace(**overrides), speed_rpm=rpm, load_nm=load, cycles=12, seed=7),
           tmp_path / "r.mcap", progress=False)
    assert main(["process", str(tmp_path / "r.mcap"), "-o", str(tmp_path / "p.mcap"), "-q"]) == 0
    raw, derived = open_recording(tmp_path / "r.mcap"), open_recording(tmp_path / "p.mcap")
    truth = _truth_rpm(raw, derived)
    measured, over_angle = measured_speed_rpm(derived), mean_omega_over_angle_rpm(derived)
    omega = np.concatenate([b.omega_rad_s for b in raw.blocks("/truth/kinematics")])
    print(f"{label}: omega {100 * omega.std() / omega.mean():.1f} % RMS; truth {truth:.4f} rpm, revolutions per "
          f"time {measured / truth - 1:+.1e}, mean over angle {over_angle / truth - 1:+.2e}")
    assert abs(measured / truth - 1) < 2e-5
    bias = over_angle / truth - 1
    assert bias > 50 * abs(measured / truth - 1)  # the old figure: fast stretches weigh more
    assert bias > (0.05 if label == "cranking-like" else 1e-4)
    cs = load_cycles(tmp_path / "p.mcap")  # per cycle: the harmonic mean of omega over the cycle's angles
    from crankpress.model.multi import cycle_speed_rpm

    per_cycle = cycle_speed_rpm(cs)
    tk = raw.blocks("/truth/kinematics")
    theta = np.concatenate([b.theta0_deg + b.step_deg * np.arange(len(b)) for b in tk])
    t = np.concatenate([b.t_s for b in tk])
    step = cs.theta_deg[0, 1] - cs.theta_deg[0, 0]
    want = [revolutions_per_time_rpm(720.0, np.interp(th[-1] + step, theta, t) - np.interp(th[0], theta, t))
            for th in cs.theta_deg]
    err = np.max(np.abs(per_cycle / np.array(want) - 1))
    print(f"{label}: per cycle {err:.1e} from the truth, mean over angle "
          f"{np.max(np.mean(cs.omega_rad_s, axis=1) * 30 / np.pi / want - 1):+.2e}")
    assert err < (2e-3 if label == "cranking-like" else 2e-4)


def test_revolutions_per_time_is_the_harmonic_mean_over_angle():
    theta = np.linspace(0.0, 720.0, 7201)[:-1]
    omega = 40.0 * (1.0 + 0.3 * np.sin(np.deg2rad(2 * theta)))  # rad/s, uneven
    time = np.sum(np.deg2rad(0.1) / omega)
    assert speed_over_angle_rpm(omega) == pytest.approx(revolutions_per_time_rpm(720.0, time), rel=1e-12)
    assert np.mean(omega) * 30 / np.pi / speed_over_angle_rpm(omega) - 1 == pytest.approx(0.0483, abs=1e-4)


def test_info_and_viewer_show_the_measured_speed(tmp_path, capsys):
    """A recording without a stated speed: `info` and the viewer's test point measure it."""
    cfg = SimConfig().replace(**CASES[0][1])
    blocks = [b for b in SimTestBed(cfg, speed_rpm=400.0, load_nm=5.0, cycles=4, seed=3).blocks()
              if isinstance(b, B.CounterBlock)]
    from crankpress.recording.recorder import Recorder

    with Recorder(tmp_path / "bare.mcap", metadata={"test_point": {"load_nm": 5.0}}) as rec:
        for b in blocks:
            rec.write(b)
    bare = open_recording(tmp_path / "bare.mcap")
    speed = measured_speed_rpm(bare)
    assert speed == pytest.approx(400.0, rel=0.02)
    assert main(["info", str(tmp_path / "bare.mcap")]) == 0
    out = capsys.readouterr().out
    assert f"speed_rpm={speed:.1f} (measured: revolutions per time)" in out, out
    tp = shown_metadata(bare)["test_point"]
    assert tp["speed_rpm"] == round(speed, 1) and tp["speed_from"] == "measured: revolutions per time"
