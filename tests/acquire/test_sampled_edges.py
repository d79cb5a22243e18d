"""Edges of sampled tooth signals: accuracy at 40 dB SNR, gaps, chunking, NumPy reference."""

import numpy as np
import pytest
from helpers.teeth import FS, tooth_signal

from crankpress.acquire.sampled_edges import EdgeState, extract_edges, find_gaps
from crankpress.cli import main


def reference_edges(x, fs, low, high):
    """Plain-Python statement of the rule: armed at <= low, fires at >= high, timed at the
    last upward crossing of the mid level before that (linear interpolation)."""
    level = 0.5 * (low + high)
    out, armed, pending = [], False, None
    for i, v in enumerate(x):
        if armed:
            if v < level:
                pending = None
            elif pending is None and i > 0 and x[i - 1] < level:
                pending = i - 1 + (level - x[i - 1]) / (v - x[i - 1])
            if v >= high and pending is not None:
                out.append(pending)
                armed, pending = False, None
        elif v <= low:
            armed = True
    return np.array(out) / fs


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_edges_within_two_percent_of_sample_interval_rms(seed):
    x, t_true, k = tooth_signal(seed)
    t = extract_edges(x, FS, -0.5, 0.5)
    assert t.size == t_true.size
    err = (t - t_true) * FS
    rms = float(np.sqrt(np.mean(err**2)))
    assert rms < 0.02, rms
    assert abs(float(np.mean(err))) < 0.005


def test_gap_found_in_every_revolution():
    x, t_true, k = tooth_signal(4, revs=30)
    t = extract_edges(x, FS, -0.5, 0.5)
    gap = find_gaps(t, missing=2)
    expect = (np.mod(k, 60) == 0) & (np.arange(k.size) > 0)
    assert np.array_equal(gap.astype(bool), expect)
    assert gap.sum() == 29  # every revolution after the first (whose gap precedes the data)


def test_hysteresis_rejects_noise_around_the_level():
    rng = np.random.default_rng(0)
    x = np.concatenate([np.full(50, -1.0), 0.1 * rng.standard_normal(400), np.full(50, 1.0)])
    t = extract_edges(x, 1.0, -0.5, 0.5)
    assert t.size == 1 and 430 <= t[0] <= 450  # the last upward level crossing before high


def test_kernel_matches_reference_and_chunks():
    x, _, _ = tooth_signal(5, revs=3)
    whole = extract_edges(x, FS, -0.5, 0.5)
    np.testing.assert_allclose(whole, reference_edges(x, FS, -0.5, 0.5), rtol=0, atol=1e-15)
    state, parts = EdgeState(), []
    for a, b in [(0, 1), (1, 777), (777, 5000), (5000, 5001), (5001, x.size)]:
        parts.append(extract_edges(x[a:b], FS, -0.5, 0.5, state=state))
    np.testing.assert_array_equal(np.concatenate(parts), whole)
    falling = extract_edges(-x, FS, -0.5, 0.5, falling=True)
    np.testing.assert_array_equal(falling, whole)


def test_bad_thresholds_are_refused():
    with pytest.raises(ValueError, match="low < high"):
        extract_edges(np.zeros(3), 1.0, 1.0, 0.0)


def test_csv_import_of_a_sampled_pickup(tmp_path, capsys):
    x, t_true, k = tooth_signal(6, revs=4)
    t = np.arange(x.size) / FS
    csv = tmp_path / "scope.csv"
    np.savetxt(csv, np.column_stack([t, x]), delimiter=",", header="time_s,hall", comments="", fmt="%.9g")
    m = tmp_path / "hall.toml"
    m.write_text('[csv]\ntime_column = "time_s"\n\n[sampled.crank]\ncolumn = "hall"\n'
                 'kind = "teeth"\nlow = -0.5\nhigh = 0.5\nteeth = 60\nmissing = 2\n')
    out = tmp_path / "scope.mcap"
    assert main(["import", str(csv), "--map", str(m), "-o", str(out), "-q"]) == 0
    from crankpress.recording.reader import open_recording

    blocks = open_recording(out).blocks("/raw/teeth/crank")
    ticks = np.concatenate([b.ticks for b in blocks]).astype(np.int64)
    gap = np.concatenate([b.gap for b in blocks])
    assert ticks.size == t_true.size and gap.sum() == 3
    err_s = ticks / 80e6 - t_true
    assert np.sqrt(np.mean(err_s**2)) * FS < 0.03  # 9-digit CSV times and 12.5 ns ticks
    m.write_text('[sampled.crank]\ncolumn = "nope"\nlow = -0.5\nhigh = 0.5\n[csv]\ntime_column = "time_s"\n')
    assert main(["import", str(csv), "--map", str(m), "-o", str(tmp_path / "x.mcap"), "-q"]) == 2
    assert "mapped column 'nope'" in capsys.readouterr().err
