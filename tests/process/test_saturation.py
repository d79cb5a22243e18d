"""ADC saturation and clipped columns: the per-cycle rule, on quantised and clipped traces and
through the chain on simulated engines whose sensor range is too small."""

import numpy as np
import pytest

from crankpress.acquire.sim.config import SimConfig
from crankpress.acquire.sim.testbed import SimTestBed
from crankpress.process.pipeline import PipelineConfig, run
from crankpress.process.saturation import (
    FLAT_DROP_QUANTA,
    FLAT_FIT_MIN,
    FLAT_MARGIN_QUANTA,
    FLAT_MARGIN_SD,
    FLAT_MIN_RUN,
    SaturationState,
    adc_rails,
    saturated_fraction,
    saturation_add,
    window_saturation,
)
from crankpress.recording import blocks as B


def _peak(n_per_deg: float, width_deg: float = 30.0, peak_bar: float = 50.0) -> np.ndarray:
    """A smooth pressure-like peak over -180..180 deg, ``n_per_deg`` samples a degree."""
    th = np.arange(-180.0, 180.0, 1.0 / n_per_deg)
    return 1.0 + (peak_bar - 1.0) * np.exp(-0.5 * (th / width_deg) ** 2)


@pytest.mark.parametrize("bits", [10, 12, 14, 16])
@pytest.mark.parametrize("n_per_deg", [0.5, 4.0, 30.0])
@pytest.mark.parametrize("width_deg", [8.0, 30.0, 60.0])
def test_quantised_peaks_are_not_clipped(bits, n_per_deg, width_deg):
    """A smooth peak quantised by a 10..16-bit ADC of +-150 bar (as coarse as 0.3 bar a code), from
    0.5 to 30 samples a degree (runs of up to ~60 equal codes at the top): never a flat top."""
    q = 300.0 / (1 << bits)
    for shift in np.linspace(0.0, 1.0, 7, endpoint=False):  # where the peak falls between two codes
        codes = np.rint(_peak(n_per_deg, width_deg) / q + shift).astype(np.int16)
        assert saturated_fraction(codes, (-(1 << (bits - 1)), (1 << (bits - 1)) - 1)) == 0.0
        # the same as a float column printed to the quantum
        assert saturated_fraction(codes * q, None) == 0.0


@pytest.mark.parametrize("clip", [0.64, 0.9, 0.99])
def test_clipped_float_column_is_found(clip):
    """A float column cut at 64..99 % of its peak: the samples of the flat top are counted."""
    p = _peak(10.0)
    top = clip * p.max()
    clipped = np.minimum(p, top)
    frac = saturated_fraction(clipped, None)
    assert frac == pytest.approx(np.mean(clipped == top))
    assert frac > 0.0
    # printed to 4 decimals (a text export): still found
    assert saturated_fraction(np.round(clipped, 4), None) > 0.0


def _noisy_coarse_peak(rng, cut_quanta: float | None, q: float = 0.0183) -> np.ndarray:
    """A 34 bar peak (8 deg wide) at 2.8 samples a degree (6000 rpm at 100 kS/s), 0.02 bar of noise,
    16-bit codes of 0.0183 bar; cut ``cut_quanta`` below its peak (None: not cut)."""
    th = np.arange(-60.0, 60.0, 1 / 2.8) + rng.uniform(0.0, 1 / 2.8)
    p = 1.0 + 34.0 * np.exp(-0.5 * (th / 8.0) ** 2) + rng.normal(0.0, 0.02, th.size)
    if cut_quanta is not None:
        p = np.minimum(p, 35.0 - cut_quanta * q)
    return np.rint(p / q).astype(np.int16)


def _falls_off_a_run(codes: np.ndarray) -> bool:
    """A run of FLAT_MIN_RUN codes at the top from which the trace falls by FLAT_DROP_QUANTA one run
    length beyond both ends: the drop test alone (which noise at the top can pass)."""
    x = codes.astype(np.float64)
    at = x == x.max()
    edges = np.flatnonzero(np.diff(np.concatenate(([0], at.view(np.int8), [0]))))
    for a, b in zip(edges[::2], edges[1::2]):
        drops = [x.max() - x[i] for i in (a - (b - a), 2 * b - a - 1) if 0 <= i < x.size]
        if b - a >= FLAT_MIN_RUN and drops and min(drops) > FLAT_DROP_QUANTA:
            return True
    return False


def test_noise_held_at_a_coarse_peak_is_not_clipped_and_a_cut_is():
    """At ~3 samples a degree noise holds a smooth peak at one code for 4-5 samples, and its flanks fall
    by more than 12 quanta beyond: the drop test alone flagged 1.5 % of such windows (6000 rpm on the
    simulator: 5 of 475 cycles). The parabola through the flanks says that the peak is there, not
    above: at most 1 in 1000 are flagged. Cut 10 quanta (0.5 % of Pmax) below the peak, all but 1 in
    1000 are."""
    rng = np.random.default_rng(1)
    smooth = [_noisy_coarse_peak(rng, None) for _ in range(2000)]
    assert sum(map(_falls_off_a_run, smooth)) >= 15  # the case this is about occurs
    assert sum(saturated_fraction(w, None) > 0.0 for w in smooth) <= 2
    cut = [_noisy_coarse_peak(rng, 10.0) for _ in range(2000)]
    assert sum(saturated_fraction(w, None) > 0.0 for w in cut) >= 1998


def test_codes_at_the_rail():
    """Integer codes at either end of the converter's range are saturated, even one sample; a float
    column has no known rail, and a dead (constant) channel is not a flat top."""
    codes = np.rint(_peak(4.0) * 100.0).astype(np.int16)
    rails = (-8192, 8191)
    assert saturated_fraction(codes, rails) == 0.0
    low = codes.copy()
    low[:5] = -8192
    assert saturated_fraction(low, rails) == pytest.approx(5 / codes.size)
    high = codes.copy()
    high[int(np.argmax(codes))] = 8191  # one sample at the top code
    assert saturated_fraction(high, rails) == pytest.approx(1 / codes.size)
    assert saturated_fraction(np.full(100, 7, dtype=np.int16), None) == 0.0
    assert adc_rails({"sensors": {"adc": {"bits": 14}}}) == (-8192, 8191)
    assert adc_rails({}) == (-32768, 32767)
    assert adc_rails({}, np.dtype(np.float32)) is None


def _cycles(cfg: SimConfig, **kw):
    tb = SimTestBed(cfg, cycles=8, **kw)
    blocks = list(tb.blocks())
    truth = {(b.cycle, b.cylinder): b for b in blocks if isinstance(b, B.TruthCycle)}
    pc = PipelineConfig(tdc_offset_deg=0.0, adc_rails=adc_rails(tb.metadata()))
    out = [b for b in run(iter(blocks), pc) if isinstance(b, B.CycleMetrics)]
    return out, truth


@pytest.mark.slow
def test_sensor_range_too_small_flags_every_clipped_cycle():
    """A 2 bar/V sensor on the +-10 V ADC (rail at 20 bar relative) at 40 N m: every cycle reads the
    rail (Pmax some 30 % low) and is flagged SATURATED with its share; with 15 bar/V none is."""
    out, truth = _cycles(SimConfig().replace(pressure_sensor={"bar_per_volt": 2.0}), speed_rpm=1500, load_nm=40)
    assert out and all(b.flags & B.CycleFlag.SATURATED for b in out)
    assert all(0.01 < b.saturation_fraction < 0.2 for b in out)
    err = [b.pmax_bar / truth[(b.cycle, b.cylinder)].pmax_bar - 1 for b in out if (b.cycle, b.cylinder) in truth]
    assert np.median(err) < -0.2  # what the flag protects against
    good, _ = _cycles(SimConfig(), speed_rpm=1500, load_nm=40)
    assert good and not any(b.flags & B.CycleFlag.SATURATED for b in good)
    assert all(b.saturation_fraction == 0.0 for b in good)


@pytest.mark.slow
def test_clipping_amplifier_below_the_rail_is_a_flat_top():
    """The charge amplifier clipping at 1.5 V (22 bar), well inside the 14-bit ADC's range: no code at
    the rail, the flat top is found. A 12-bit and a 16-bit noiseless ADC at 600 rpm (long runs of one
    code at the peak) flag nothing."""
    out, _ = _cycles(SimConfig().replace(pressure_sensor={"clip_v": 1.5}), speed_rpm=1500, load_nm=40)
    assert out and all(b.flags & B.CycleFlag.SATURATED for b in out)
    for bits in (12, 16):
        cfg = SimConfig().replace(adc={"bits": bits}, pressure_sensor={"noise_bar": 0.0})
        ok, _ = _cycles(cfg, speed_rpm=600, load_nm=10)
        assert ok and not any(b.flags & B.CycleFlag.SATURATED for b in ok)


def _reference_fraction(samples: np.ndarray, rails) -> float:
    """The rule in plain NumPy, one window (the kernel :func:`saturated_fraction` runs must agree to the bit)."""
    x = np.asarray(samples)
    n = x.shape[0]
    if not n:
        return float("nan")
    bad = np.zeros(n, dtype=bool)
    if rails is not None and np.issubdtype(x.dtype, np.integer):
        bad |= (x <= rails[0]) | (x >= rails[1])
    xf = x.astype(np.float64)
    finite = np.isfinite(xf)
    if finite.sum() > FLAT_MIN_RUN:
        top = float(np.max(xf[finite]))
        at = xf == top
        with np.errstate(invalid="ignore"):
            steps = np.abs(np.diff(xf))
        steps = steps[np.isfinite(steps) & (steps > 0)]
        q = float(steps.min()) if steps.size else 0.0
        edges = np.flatnonzero(np.diff(np.concatenate(([0], at.view(np.int8), [0]))))
        for a, b in zip(edges[::2], edges[1::2]):
            run = b - a
            if run < FLAT_MIN_RUN or run == n:
                continue
            drops = [top - xf[i] for i in (a - run, b - 1 + run) if 0 <= i < n and finite[i]]
            if drops and min(drops) > FLAT_DROP_QUANTA * q and not _reference_held_peak(xf, a, b, top, q):
                bad[a:b] = True
    return float(bad.mean())


def _reference_held_peak(xf: np.ndarray, a: int, b: int, top: float, q: float) -> bool:
    """The parabola through the run's flanks (the same sums, in the same order, as the kernel), concave
    and within the margin of the run at its centre."""
    m = max(FLAT_FIT_MIN, (b - a) // 4)
    centre, half = 0.5 * (a + b - 1), 0.5 * (b - a) + m
    js = [j for j in range(max(a - m, 0), min(b + m, xf.size)) if not a <= j < b and np.isfinite(xf[j])]
    if len(js) < 4:
        return False
    u = np.array([(j - centre) / half for j in js])
    y = xf[js] - top
    sums = [0.0] * 8  # s0..s4, t0..t2, accumulated sample by sample as the kernel does
    for uj, yj in zip(u.tolist(), y.tolist()):
        uu = uj * uj
        for k, v in enumerate((1.0, uj, uu, uu * uj, uu * uu, yj, yj * uj, yj * uu)):
            sums[k] += v
    s0, s1, s2, s3, s4, t0, t1, t2 = sums
    c00, c01, c02 = s2 * s4 - s3 * s3, s2 * s3 - s1 * s4, s1 * s3 - s2 * s2
    det = s0 * c00 + s1 * c01 + s2 * c02
    if not det > 1e-12 * s0 * s2 * s4:
        return False
    c11, c12, c22 = s0 * s4 - s2 * s2, s1 * s2 - s0 * s3, s0 * s2 - s1 * s1
    b0 = (c00 * t0 + c01 * t1 + c02 * t2) / det
    b1 = (c01 * t0 + c11 * t1 + c12 * t2) / det
    b2 = (c02 * t0 + c12 * t1 + c22 * t2) / det
    if not b2 < 0.0:
        return False
    ssr = 0.0
    for uj, yj in zip(u.tolist(), y.tolist()):
        r = yj - (b0 + b1 * uj + b2 * uj * uj)
        ssr += r * r
    sd = float(np.sqrt(ssr / (s0 - 3.0) * c00 / det))
    return abs(b0) <= FLAT_MARGIN_QUANTA * q + FLAT_MARGIN_SD * sd


def _windows_of_every_kind(rng) -> list:
    """Windows the rule must get right: clipped and quantised peaks, rails, NaN/inf, flat, tiny."""
    p = _peak(10.0)
    out = [np.minimum(p, c * p.max()) for c in (0.5, 0.9, 0.999)]
    out += [np.round(np.minimum(p, 0.8 * p.max()), 3), np.full(50, 3.0), np.array([1.0, 2.0, 2.0, 2.0]),
            np.array([]), np.array([5.0]), np.array([np.nan] * 6)]
    codes = np.rint(p * 300.0).astype(np.int16)
    out += [np.minimum(codes, 8191).astype(np.int16), np.maximum(codes - 9000, -8192).astype(np.int16), codes]
    for _ in range(40):  # random clipped steps with runs of every length, NaN and inf among them
        x = np.rint(np.cumsum(rng.normal(0.0, 3.0, rng.integers(2, 300)))).clip(-20, 20)
        x[rng.random(x.size) < 0.02] = rng.choice([np.nan, np.inf, -np.inf])
        out.append(x)
        out.append(np.nan_to_num(x, nan=0.0, posinf=20.0, neginf=-20.0).astype(np.int16))
    return out


def test_kernel_matches_the_numpy_rule_to_the_bit():
    rng = np.random.default_rng(3)
    for x in _windows_of_every_kind(rng):
        for rails in (None, (-20, 20), (-8192, 8191)):
            want, got = _reference_fraction(x, rails), saturated_fraction(x, rails)
            assert (want == got) or (want != want and got != got), (x, rails, want, got)


def _state(codes: np.ndarray, cuts: list, rails, drop: int | None = None, again: int | None = None) -> SaturationState:
    """A state holding ``codes`` (n, 2) as blocks cut at ``cuts`` (block ``drop`` left out: a gap; block
    ``again`` added twice: blocks that overlap)."""
    ch = tuple(B.AnalogChannel(name, "bar", 1.0, 0.0, 1.0, 0.0) for name in ("p1", "p2"))
    state = None
    edges = [0, *cuts, codes.shape[0]]
    for k, (a, b) in enumerate(zip(edges, edges[1:])):
        if k != drop:
            state = saturation_add(state, B.AnalogBlock(ch, 1000.0, a, codes[a:b], a / 1000.0), rails)
        if k == again:
            state = saturation_add(state, B.AnalogBlock(ch, 1000.0, a, codes[a:b], a / 1000.0), rails)
    return state


def test_windows_at_once_match_each_window_alone_however_the_blocks_are_cut():
    """window_saturation over blocks cut in three ways, with a missing block, with a block held twice,
    against the rule on each window's held samples (SaturationState.samples): the same shares to the bit."""
    rng = np.random.default_rng(5)
    codes = np.rint(np.cumsum(rng.normal(0.0, 40.0, (6000, 2)), axis=0)).clip(-2000, 2000).astype(np.int16)
    t0 = np.sort(rng.uniform(-0.5, 5.5, 60))
    t1 = t0 + rng.uniform(-0.01, 0.8, 60)
    t0[3], t1[7] = np.nan, np.inf  # not known: 0
    rails = (-2000, 2000)
    want = None
    for cuts, drop, again in (([1000, 2000, 3000, 4000, 5000], None, None), ([1], None, None),
                              ([777, 2500, 2501, 5999], None, None), ([1000, 2000, 3000], 2, None),
                              ([1000, 2000, 3000], None, 1)):
        state = _state(codes, cuts, rails, drop, again)
        got = window_saturation(state, "p2", t0, t1, 1000.0)
        ref = np.array([cycle_reference(state, a, b) for a, b in zip(t0, t1)])
        assert np.array_equal(got, ref)
        assert got.max() > 0.0  # the windows do reach the rails
        if drop is None and again is None:
            want = got if want is None else want
            assert np.array_equal(got, want)  # chunk-size invariant


def cycle_reference(state: SaturationState, t_start_s: float, t_end_s: float) -> float:
    if not (np.isfinite(t_start_s) and np.isfinite(t_end_s)):
        return 0.0
    f = _reference_fraction(state.samples("p2", int(np.ceil(t_start_s * 1000.0)),
                                          int(np.floor(t_end_s * 1000.0)) + 1), state.rails)
    return f if f == f else 0.0


def test_saturation_of_the_chain_does_not_depend_on_the_blocks():
    """A recording whose sensor range is too small for some of its cycles (their codes at the ADC rail)
    processed in the source's 0.1 s blocks and coalesced into 4 s runs: the same share and flags for
    every cycle."""
    from crankpress.process.coalesce import coalesce
    tb = SimTestBed(SimConfig().replace(pressure_sensor={"bar_per_volt": 2.4}), cycles=8, speed_rpm=1500,
                    load_nm=35)
    blocks = list(tb.blocks())
    pc = PipelineConfig(tdc_offset_deg=0.0, adc_rails=adc_rails(tb.metadata()))
    live = [(b.cycle, b.cylinder, b.saturation_fraction, b.flags) for b in run(iter(blocks), pc)
            if isinstance(b, B.CycleMetrics)]
    runs = [(b.cycle, b.cylinder, b.saturation_fraction, b.flags) for b in run(coalesce(blocks, 4.0), pc)
            if isinstance(b, B.CycleMetrics)]
    assert sorted(live) == sorted(runs)  # the order of the cylinders' cycles follows the blocks
    assert sum(f > 0.0 for _, _, f, _ in live) >= 3
