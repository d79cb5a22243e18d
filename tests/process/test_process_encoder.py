"""Edges, revolution indexing, calibration and kinematics against the simulator's truth."""

import dataclasses

import numpy as np
import pytest
import scipy.signal

from crankpress.acquire.sim.config import SimConfig
from crankpress.acquire.sim.sensors import unwrap_ticks
from crankpress.acquire.sim.testbed import SimTestBed
from crankpress.process.calibration import (
    CalibrationError,
    EncoderCalibration,
    calibrate_from_blocks,
)
from crankpress.process.edges import CounterGapError, EdgeState, edges_step
from crankpress.process.interp import lagrange4
from crankpress.process.kinematics import kinematics_flush, kinematics_init, kinematics_step
from crankpress.process.order_filter import order_filter_sos
from crankpress.process.revolutions import RevolutionState, revolutions_step
from crankpress.recording.blocks import CounterBlock, TruthEncoder, TruthKinematics


def counters(blocks):
    return [b for b in blocks if isinstance(b, CounterBlock)]


@pytest.fixture(scope="module")
def coast():
    return list(SimTestBed(mode="coast_down", seed=0).blocks())


@pytest.fixture(scope="module")
def calibration(coast):
    return calibrate_from_blocks(counters(coast), source="coast")


@pytest.fixture(scope="module")
def nominal():
    bed = SimTestBed(speed_rpm=1000, load_nm=10, cycles=60, seed=2)
    return bed, list(bed.blocks())


def run_kinematics(blocks, cal, step_deg=1.0):
    es, rs, ks = EdgeState(), RevolutionState(), kinematics_init(cal, step_deg=step_deg)
    grids, flagged = [], []
    for b in counters(blocks):
        es, e = edges_step(es, b)
        rs, r = revolutions_step(rs, e)
        flagged += list(r.reasons)
        ks, g = kinematics_step(ks, r)
        grids += g
    ks, g = kinematics_flush(ks)
    return grids + g, flagged, ks


def truth_grid(blocks):
    tk = [b for b in blocks if isinstance(b, TruthKinematics)]
    th = np.concatenate([b.theta0_deg + np.arange(len(b)) * b.step_deg for b in tk])
    return th, np.concatenate([b.t_s for b in tk]), np.concatenate([b.omega_rad_s for b in tk]), \
        np.concatenate([b.alpha_rad_s2 for b in tk])


# -- edges -------------------------------------------------------------------------


def test_unwrap_kernel_matches_numpy_reference_across_wrap():
    cfg = SimConfig().replace(counters={"start_ticks": 2**32 - 80_000_000})  # wraps after 1 s
    bed = SimTestBed(cfg, speed_rpm=1000, load_nm=10, cycles=20, seed=1, keep_edge_times=True)
    blocks = counters(bed.blocks())
    state, ticks = EdgeState(), {"rev": [], "deg": []}
    for b in blocks:
        state, e = edges_step(state, b)
        ticks[e.channel].append(e.ticks)
    for ch in ("rev", "deg"):
        got = np.concatenate(ticks[ch])
        raw = np.concatenate([b.ticks for b in blocks if b.channel == ch])
        assert np.any(np.diff(raw.astype(np.int64)) < 0)  # the counter really wrapped
        exact = np.floor(bed.truth_edge_times_s(ch) * 80e6).astype(np.int64)
        assert np.array_equal(got, exact)
        if ch == "rev":
            assert np.array_equal(got, unwrap_ticks(raw))  # NumPy reference


def test_lost_counter_block_is_an_error(nominal):
    _, blocks = nominal
    deg = [b for b in counters(blocks) if b.channel == "deg"]
    rev = [b for b in counters(blocks) if b.channel == "rev"]
    state, _ = edges_step(EdgeState(), rev[0])
    state, _ = edges_step(state, deg[0])
    with pytest.raises(CounterGapError, match="edges lost"):
        edges_step(state, deg[2])


# -- revolutions -----------------------------------------------------------------------


def inject(blocks, kind, edge):
    """Copy of the counter blocks with one fault injected into the 'deg' train at ``edge``."""
    out, seen = [], 0
    for b in counters(blocks):
        if b.channel != "deg":
            out.append(b)
            continue
        if not (b.first_edge <= edge < b.first_edge + len(b)):
            out.append(dataclasses.replace(b, first_edge=b.first_edge + seen))
            continue
        k = edge - b.first_edge
        t = b.ticks.copy()
        if kind == "missing":
            t = np.delete(t, k)
            seen = -1
        elif kind == "extra":
            t = np.insert(t, k + 1, np.uint32((int(t[k]) + (int(t[k + 1]) - int(t[k])) % 2**32 // 2) % 2**32))
            seen = 1
        elif kind == "glitch":
            t[k] = np.uint32((int(t[k]) + 6000) % 2**32)  # edge displaced by ~0.45 deg
        out.append(dataclasses.replace(b, ticks=t, first_edge=b.first_edge))
        # later blocks shift their sequence numbers by the edges added or removed
    return out


@pytest.mark.parametrize("kind", ["missing", "extra", "glitch"])
def test_faulty_revolution_is_flagged_and_excluded(nominal, calibration, kind):
    _, blocks = nominal
    edge = 360 * 17 + 123  # revolution 17, mark 123
    grids, flagged, state = run_kinematics(inject(blocks, kind, edge), calibration)
    assert [r for r, _ in flagged] == [17]
    reason = dict(flagged)[17]
    assert {"missing": "359 marks", "extra": "361 marks", "glitch": "counter glitch"}[kind] in reason
    theta = np.concatenate([g.theta_deg for g in grids])
    assert not np.any((theta >= 17 * 360) & (theta < 18 * 360))  # nothing from the bad revolution
    assert len({g.segment for g in grids}) == 2  # the filter restarted after it
    assert state.excluded[0][0] == 17


def test_clean_recording_flags_nothing(nominal, calibration):
    _, blocks = nominal
    _, flagged, _ = run_kinematics(blocks, calibration)
    assert flagged == []


# -- calibration -------------------------------------------------------------------


def test_calibration_recovers_error_pattern(coast, calibration):
    truth = [b for b in coast if isinstance(b, TruthEncoder)][0].mark_deg
    pattern = truth - np.arange(360)
    est = calibration.mark_deg - np.arange(360)
    assert abs(pattern.sum()) < 1e-9 and abs(est.sum()) < 1e-9
    resid = est - pattern
    assert np.sqrt(np.mean(resid**2)) <= 0.10 * pattern.std()
    assert 5 <= calibration.revolutions_used <= 15


def test_calibration_json_roundtrip(tmp_path, calibration):
    path = tmp_path / "encoder.json"
    calibration.save(path)
    back = EncoderCalibration.load(path)
    assert back.mark_deg.tobytes() == calibration.mark_deg.tobytes()
    assert back.source == "coast" and path.read_text().lstrip().startswith("{")
    with pytest.raises(FileExistsError):
        calibration.save(path)
    (tmp_path / "bad.json").write_text('{"kind": "something else"}')
    with pytest.raises(CalibrationError, match="not a crankpress encoder calibration"):
        EncoderCalibration.load(tmp_path / "bad.json")


def test_calibration_needs_a_coast_down(nominal):
    _, blocks = nominal
    few = [b for b in counters(blocks) if b.time_s < 0.3]
    with pytest.raises(CalibrationError):
        calibrate_from_blocks(few)


# -- kinematics ---------------------------------------------------------------------


def numpy_lagrange4(x, y, q):
    """Reference: np.polyfit of degree 3 through the same 4 nodes."""
    out = []
    for v in q:
        i = int(np.clip(np.searchsorted(x, v, side="right") - 1, 1, len(x) - 3))
        c = np.polyfit(x[i - 1:i + 3] - v, y[i - 1:i + 3], 3)
        out.append(c[-1])
    return np.array(out)


def test_lagrange_kernel_matches_numpy():
    rng = np.random.default_rng(0)
    x = np.cumsum(rng.uniform(0.5, 1.5, 40))
    y = np.sin(x / 3)
    q = np.sort(rng.uniform(x[1], x[-3], 200))
    np.testing.assert_allclose(lagrange4(x, y, q), numpy_lagrange4(x, y, q), rtol=1e-9, atol=1e-12)


def test_lagrange_grid_kernel_equals_the_general_one_at_the_grid():
    """The uniform-grid variant (queries made in the loop) gives the general kernel's values."""
    from crankpress.process.interp import _lagrange4_grid
    rng = np.random.default_rng(1)
    x = np.cumsum(rng.uniform(0.5, 1.5, 400))
    y = np.sin(x / 3)
    step, j0 = 0.1, int(np.ceil(x[1] / 0.1))
    n = int((x[-2] - j0 * step) / step)
    out = np.full(n, np.nan)
    _lagrange4_grid(x, y, j0, step, out)
    np.testing.assert_array_equal(out, lagrange4(x, y, (j0 + np.arange(n)) * step))
    np.testing.assert_allclose(out[::50], numpy_lagrange4(x, y, (j0 + np.arange(n)[::50]) * step),
                               rtol=1e-9, atol=1e-12)


def accel_errors(blocks, grids, bed):
    th, tt, tw, ta = truth_grid(blocks)
    sos = order_filter_sos(360)
    ref_a = scipy.signal.sosfiltfilt(sos, ta)
    theta = np.concatenate([g.theta_deg for g in grids])
    a = np.concatenate([g.alpha_rad_s2 for g in grids])
    idx = np.round(theta + bed.metadata()["trigger_angle_deg"] - th[0]).astype(int)
    keep = (theta > 1000) & (theta < theta[-1] - 1000)
    err = a[keep] - ref_a[idx[keep]]
    ref = ref_a[idx[keep]]
    return np.corrcoef(a[keep], ref)[0, 1], np.sqrt(np.mean(err**2)) / np.sqrt(np.mean(ref**2))


def test_calibrated_acceleration_matches_truth(nominal, calibration):
    bed, blocks = nominal
    grids, _, _ = run_kinematics(blocks, calibration)
    corr, rel = accel_errors(blocks, grids, bed)
    assert corr >= 0.99 and rel <= 0.05
    uncal_corr, uncal_rel = accel_errors(blocks, run_kinematics(blocks, None)[0], bed)
    assert uncal_rel > 4 * rel  # why calibration exists (figures in docs/processing.md)


def test_grid_times_and_speed_match_truth(nominal, calibration):
    bed, blocks = nominal
    grids, _, _ = run_kinematics(blocks, calibration)
    th, tt, tw, _ = truth_grid(blocks)
    theta = np.concatenate([g.theta_deg for g in grids])
    t = np.concatenate([g.t_s for g in grids])
    idx = np.round(theta + bed.metadata()["trigger_angle_deg"] - th[0]).astype(int)
    assert np.max(np.abs(t - tt[idx])) < 50e-9  # grid times within a few counter ticks
    w = np.concatenate([g.omega_raw_rad_s for g in grids])
    assert np.max(np.abs(w - tw[idx]) / tw[idx]) < 2e-4


def split_counter_blocks(blocks, rng, max_size):
    """The same edges re-cut into random block sizes, interleaved by time."""
    out = []
    for ch in ("rev", "deg"):
        bl = [b for b in counters(blocks) if b.channel == ch]
        ticks = np.concatenate([b.ticks for b in bl])
        times = np.concatenate([np.full(len(b), b.time_s) for b in bl])
        i = 0
        while i < len(ticks):
            n = int(rng.integers(1, max_size + 1))
            out.append(dataclasses.replace(bl[0], first_edge=i, ticks=ticks[i:i + n], time_s=float(times[i])))
            i += n
    return sorted(out, key=lambda b: (b.time_s, b.channel != "rev"))


@pytest.mark.parametrize("max_size", [7, 5000, 100_000])
def test_chunk_size_invariance(nominal, calibration, max_size):
    _, blocks = nominal
    whole, _, _ = run_kinematics(blocks, calibration)
    parts, _, _ = run_kinematics(split_counter_blocks(blocks, np.random.default_rng(max_size), max_size), calibration)
    cat = lambda gs, f: np.concatenate([getattr(g, f) for g in gs])  # noqa: E731
    assert cat(whole, "theta_deg").tobytes() == cat(parts, "theta_deg").tobytes()
    for f in ("t_s", "omega_raw_rad_s", "alpha_raw_rad_s2"):  # causal: bit-exact
        assert cat(whole, f).tobytes() == cat(parts, f).tobytes(), f
    for f in ("omega_rad_s", "alpha_rad_s2"):  # look-ahead stage: within 1e-9
        ref = cat(whole, f)
        np.testing.assert_allclose(cat(parts, f), ref, rtol=0, atol=1e-9 * np.sqrt(np.mean(ref**2)))
