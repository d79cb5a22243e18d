"""Knock figures (process/knock.py): the kernel against its SciPy reference, a synthetic burst of
known amplitude and frequency found and rated, the Nyquist bound, and the simulator's knock
found against its truth on two engines of different bore."""

import math

import numpy as np
import pytest
import scipy.signal
from helpers.oracles_process import knock_reference
from helpers.processing import calibration, split_blocks

from crankpress.acquire.sim import combustion as cb
from crankpress.acquire.sim import sensors as sn
from crankpress.acquire.sim.config import SimConfig
from crankpress.acquire.sim.testbed import SimTestBed
from crankpress.cli.study import SIM_ENGINES
from crankpress.engine import EngineGeometry, knock_frequency_hz
from crankpress.process import knock as K
from crankpress.process.pipeline import PipelineConfig, run
from crankpress.recording import blocks as B
from crankpress.recording.info import RecordingInfo

GEOM = EngineGeometry()
TH = np.linspace(-360.0, 360.0, 7201)  # the chain's fine grid, 0.1 deg
F_HZ = K.KnockConfig().frequency_hz(GEOM)
DECAY_S, RISE_S = 0.8e-3, 0.1e-3


def _trace_bar() -> np.ndarray:
    """An analytic fired trace: polytropic compression and expansion plus a smooth combustion hump."""
    v = GEOM.cylinder_volume_m3(TH)
    return 1.0 * (v[0] / v) ** 1.3 + 30.0 * np.exp(-0.5 * ((TH - 12.0) / 12.0) ** 2)


def _burst_bar(amplitude_bar: float, onset_deg: float, deg_per_s: float, f_hz: float = F_HZ) -> np.ndarray:
    """A knock burst whose largest amplitude is ``amplitude_bar`` (the simulator's shape)."""
    shape = sn.knock_shape((TH - onset_deg) / deg_per_s, f_hz, DECAY_S, RISE_S)
    return amplitude_bar * shape / sn.knock_peak(f_hz, DECAY_S, RISE_S)


def test_draper_frequency_of_the_bore():
    """f = sqrt(gamma R T) 1.841 / (pi B): 956 m/s, 7.09 kHz at 79 mm; inversely with the bore."""
    c = math.sqrt(1.27 * 288.0 * 2500.0)
    assert knock_frequency_hz(0.079) == pytest.approx(c * 1.841 / (math.pi * 0.079), rel=1e-12)
    assert knock_frequency_hz(0.079) == pytest.approx(7093.2, abs=0.1)
    assert knock_frequency_hz(0.095) / knock_frequency_hz(0.077) == pytest.approx(77 / 95, rel=1e-12)
    with pytest.raises(ValueError, match="bore_m > 0"):
        knock_frequency_hz(0.0)


def test_filter_sections_and_steady_state_are_scipys():
    """The kernel's Butterworth sections have scipy.signal.butter's response, and its steady state
    for a constant input is scipy.signal.sosfilt_zi's."""
    fs, lo, hi = 90.0e3, 3.5e3, 17.7e3
    sos = np.empty((4, 6))
    zi = np.empty((4, 2))
    K._butter_sections(math.tan(math.pi * lo / fs), math.tan(math.pi * hi / fs), sos)
    K._steady_state(sos, zi)
    ref = np.vstack([scipy.signal.butter(4, lo, "highpass", fs=fs, output="sos"),
                     scipy.signal.butter(4, hi, "lowpass", fs=fs, output="sos")])
    w, h = scipy.signal.sosfreqz(sos, 2048, fs=fs)
    _, h_ref = scipy.signal.sosfreqz(ref, 2048, fs=fs)
    np.testing.assert_allclose(np.abs(h), np.abs(h_ref), atol=1e-12)
    np.testing.assert_allclose(zi, scipy.signal.sosfilt_zi(sos), atol=1e-12)
    assert abs(np.abs(h[np.argmin(abs(w - lo))]) - math.sqrt(0.5)) < 0.01  # -3 dB at the edges


@pytest.mark.parametrize("rpm, fs_adc", [(1000.0, 100.0e3), (3000.0, 50.0e3), (2000.0, 0.0)])
def test_kernel_matches_its_scipy_reference(rpm, fs_adc):
    rng = np.random.default_rng(int(rpm))
    speed = 6.0 * rpm
    rows = np.vstack([_trace_bar() + 0.02 * rng.standard_normal(TH.size),
                      _trace_bar() + _burst_bar(1.5, 14.0, speed) + 0.02 * rng.standard_normal(TH.size),
                      _trace_bar() + _burst_bar(0.25, 30.0, speed)])
    got = K.knock_rows(TH[0], 0.1, rows, np.full(3, speed), F_HZ, fs_adc)
    for r in range(3):
        np.testing.assert_allclose(got[r], knock_reference(TH, rows[r], speed, F_HZ, fs_adc), rtol=1e-9,
                                   atol=1e-12, equal_nan=True)
    assert np.isnan(got[0, 2]) and np.isfinite(got[1:, 2]).all()  # knock in the two bursts only


@pytest.mark.parametrize("rpm", [1000.0, 2000.0, 3000.0])
@pytest.mark.parametrize("amplitude_bar", [0.5, 3.0])
def test_synthetic_burst_is_found_and_rated(rpm, amplitude_bar):
    """A burst of known amplitude and frequency on an analytic trace: MAPO within 5 % of the
    injected amplitude, the onset within one period of the knock frequency (after the burst's
    start: its build-up), the frequency the bore's; the clean trace: no knock, MAPO at the noise."""
    speed = 6.0 * rpm
    period_deg = speed / F_HZ
    onset = 11.0
    rng = np.random.default_rng(7)
    noise = 0.02 * rng.standard_normal(TH.size)  # bar RMS: a running engine's transducer
    clean, knocking = _trace_bar() + noise, _trace_bar() + noise + _burst_bar(amplitude_bar, onset, speed)
    got = K.knock_rows(TH[0], 0.1, np.vstack([clean, knocking]), np.full(2, speed), F_HZ, 100.0e3)
    mapo, integral, onset_deg, f_hz, noise_bar = got[1]
    assert mapo == pytest.approx(amplitude_bar, rel=0.05)
    assert onset - 0.25 * period_deg <= onset_deg <= onset + period_deg
    assert f_hz == F_HZ and 0.005 < noise_bar < 0.02
    assert integral > mapo * 0.5 * DECAY_S * speed  # the burst lasts: more than half a decay at its peak
    assert np.isnan(got[0, 2]) and got[0, 0] < 6.0 * got[0, 4] and got[0, 0] < 0.1  # MAPO at the noise level


def test_integral_is_in_bar_deg():
    """A steady oscillation of amplitude A over the whole 70 deg window integrates to (2 / pi) A 70 bar deg;
    it is in the reference window too (RMS A / sqrt 2): noise, not knock."""
    speed = 12000.0
    osc = 1.0 * np.sin(2.0 * np.pi * F_HZ * TH / speed)
    got = K.knock_rows(TH[0], 0.1, (_trace_bar() + osc)[None, :], np.array([speed]), F_HZ)[0]
    assert got[1] == pytest.approx(2.0 / math.pi * 70.0, rel=0.01)
    assert got[0] == pytest.approx(1.0, rel=0.01) and got[4] == pytest.approx(math.sqrt(0.5), rel=0.01)
    assert np.isnan(got[2])


def test_knock_band_above_the_nyquist_frequency_gives_nan_and_the_reason():
    """At 25 kS/s (Nyquist 12.5 kHz) a 7.1 kHz knock band (at least up to 2 f = 14.2 kHz) cannot be seen."""
    lo, hi, reason = K.knock_band_hz(F_HZ, 12000.0, 0.1, 25.0e3)
    assert math.isnan(lo) and math.isnan(hi)
    assert "needs a Nyquist frequency of at least 17.7 kHz; the samples' is 12.5 kHz" in reason
    row = (_trace_bar() + _burst_bar(3.0, 10.0, 12000.0))[None, :]
    assert np.isnan(K.knock_rows(TH[0], 0.1, row, np.array([12000.0]), F_HZ, 25.0e3)).all()
    assert np.isfinite(K.knock_rows(TH[0], 0.1, row, np.array([12000.0]), F_HZ, 40.0e3)[0, 2])  # 16 kHz: enough
    assert np.isnan(K.knock_rows(TH[0], 0.1, row, np.array([np.nan]), F_HZ, 100.0e3)).all()  # no speed
    lo, hi, reason = K.knock_band_hz(F_HZ, 12000.0, 0.1, 100.0e3)
    assert (lo, hi, reason) == (0.5 * F_HZ, 2.5 * F_HZ, "")
    # a coarse grid bounds it too: 1 deg at 1000 rpm is 6 kS/s
    assert K.knock_band_hz(F_HZ, 6000.0, 1.0, 100.0e3)[2]


def test_simulator_knock_draws_and_shape():
    """Only full burns knock, at the Wiebe angle of knock_onset_mfb, binomially often; the added
    oscillation peaks at the drawn amplitude and is zero before its onset."""
    comb = SimConfig().replace(combustion={"knock_probability": 0.2, "knock_onset_mfb": 0.5}).combustion
    burn = np.ones((4000, 3))
    burn[::5, 0] = 0.0
    soc, dur = np.full(burn.shape, -20.0), np.full(burn.shape, 50.0)
    onset, amp = cb.draw_knock(np.random.default_rng(1), burn, soc, dur, comb)
    knocks = np.isfinite(onset)
    assert not knocks[burn == 0.0].any()
    n = int((burn == 1.0).sum())
    assert abs(knocks.sum() - 0.2 * n) <= 4.0 * math.sqrt(n * 0.2 * 0.8)
    assert cb.wiebe_fraction(onset[knocks][0], -20.0, 50.0, comb.wiebe_a, comb.wiebe_m) == pytest.approx(0.5)
    assert np.median(amp[knocks]) == pytest.approx(comb.knock_amplitude_bar, rel=0.05)
    theta = np.arange(-360.0, 1080.0, 0.01)
    on = np.full((2, 1), np.nan)
    on[1, 0] = 12.0
    added = sn.knock_bar(theta, np.zeros(1), on, np.array([[0.0], [1.7]]), 0, F_HZ, DECAY_S, RISE_S, 12000.0)
    assert np.abs(added).max() == pytest.approx(1.7, rel=1e-3)
    assert not added[theta < 720.0 + 12.0].any() and added[theta > 732.0].any()


def _knock_config(sections: dict) -> SimConfig:
    return SimConfig().replace(**sections).replace(combustion={"knock_probability": 0.3})


#: (engine sections, rpm, load): the default engine (79 mm) and the study's engine "c" (77 mm,
#: a 35 Hz driveline mode), and a 95 mm single cylinder, at other speeds and loads.
CASES = {
    "default": ({}, 2000.0, 20.0),
    "c": (SIM_ENGINES["c"], 3000.0, 10.0),
    "single 95 mm": ({"engine": {"bore_m": 0.095, "stroke_m": 0.1, "n_cylinders": 1, "firing_tdc_deg": [0.0]},
                      "adc": {"channels": ["p_cyl1", "p_man"]}}, 1000.0, 25.0),
}


@pytest.fixture(scope="module", params=list(CASES))
def knocking_run(request):
    sections, rpm, load = CASES[request.param]
    tb = SimTestBed(_knock_config(sections), speed_rpm=rpm, load_nm=load, cycles=16, seed=3)
    blocks = list(tb.blocks())
    md = tb.metadata()
    pc = PipelineConfig.for_recording(RecordingInfo.from_metadata(md), kind="encoder", calibration=calibration())
    ms = [b for b in run(blocks, pc) if isinstance(b, B.CycleMetrics)]
    return request.param, tb, blocks, md, pc, ms


@pytest.mark.slow
def test_simulated_knock_is_found_against_the_truth(knocking_run):
    """Every knocking cycle of the truth above twice the threshold is found, no other; MAPO within
    7 % of the truth's amplitude, the onset within one period of the knock frequency; the
    frequency the bore's."""
    name, tb, _, md, _, ms = knocking_run
    truth = {(k, c): (on, a) for k, c, on, a in md["test_point"]["knocks"]}
    f_hz = md["test_point"]["knock_frequency_hz"]
    assert f_hz == knock_frequency_hz(tb.geometry.bore_m)
    period_deg = 6.0 * tb.speed_rpm / f_hz
    found = missed = false_alarms = 0
    errors, onset_errors = [], []
    for m in ms:
        assert m.knock_frequency_hz == f_hz
        t = truth.get((m.cycle, m.cylinder))
        knocks = math.isfinite(m.knock_onset_deg)
        if t is None:
            false_alarms += knocks
            assert m.knock_mapo_bar < 0.1  # the noise level: 0.02 bar RMS band-passed
            continue
        if t[1] < 2.0 * K.KnockConfig().threshold_bar:
            continue
        found += knocks
        missed += not knocks
        errors.append(m.knock_mapo_bar / t[1] - 1.0)
        onset_errors.append(m.knock_onset_deg - t[0])
    print(f"{name}: {found} of {found + missed} knocking cycles found, {false_alarms} false alarms in "
          f"{len(ms) - found - missed}; MAPO error {100 * min(errors):+.1f}..{100 * max(errors):+.1f} %, "
          f"onset {min(onset_errors):+.2f}..{max(onset_errors):+.2f} deg (period {period_deg:.2f} deg)")
    assert found >= 3 and missed == 0 and false_alarms == 0
    assert max(abs(e) for e in errors) < 0.07
    assert max(abs(e) for e in onset_errors) < period_deg


@pytest.mark.slow
def test_knock_figures_do_not_depend_on_the_blocks(knocking_run):
    _, _, blocks, _, pc, ms = knocking_run
    again = [b for b in run(split_blocks(blocks, 5), pc) if isinstance(b, B.CycleMetrics)]
    def table(metrics):  # the cycles come out in the order the blocks complete them
        return np.array([[getattr(m, f) for f in K.KNOCK_FIGURES]
                         for m in sorted(metrics, key=lambda m: (m.cycle, m.cylinder))])

    assert len(again) == len(ms)
    np.testing.assert_array_equal(table(again), table(ms))


@pytest.mark.slow
def test_knock_off_leaves_the_recording_as_it_was():
    """knock_probability 0 (the default) draws nothing: the same ADC codes; on, only the
    pressure channels differ, and only after the onsets."""
    off = [b for b in SimTestBed(cycles=3, seed=2).blocks() if isinstance(b, B.AnalogBlock)]
    on_bed = SimTestBed(SimConfig().replace(combustion={"knock_probability": 1.0}), cycles=3, seed=2)
    on = [b for b in on_bed.blocks() if isinstance(b, B.AnalogBlock)]
    a, b = np.concatenate([x.codes for x in off]), np.concatenate([x.codes for x in on])
    assert a.shape == b.shape and np.array_equal(a[:, -1], b[:, -1])  # the manifold channel
    assert not np.array_equal(a[:, :-1], b[:, :-1])
    assert "knocks" not in SimTestBed(cycles=2).metadata()["test_point"]
    assert len(on_bed.metadata()["test_point"]["knocks"]) >= 3


@pytest.mark.slow
def test_knock_on_the_tooth_path():
    """The same figures on the 60-2 wheel path: the tooth times of the run on the ADC's time axis."""
    from crankpress.acquire.sampled_edges import tooth_block
    from crankpress.acquire.sim.ecu import ToothWheelConfig, tooth_times_from_truth
    from crankpress.process.coalesce import coalesce

    wheel = ToothWheelConfig(60, 2, 78.0)
    tb = SimTestBed(_knock_config({}), speed_rpm=1500.0, load_nm=20.0, cycles=12, seed=4)
    blocks = list(tb.blocks())
    t, pos = tooth_times_from_truth(blocks, wheel)
    t, pos = t[t >= 0.0], pos[t >= 0.0]  # the recording starts at the trigger (ADC sample 0)
    teeth = [tooth_block(t, (pos == 0).astype(np.uint8), teeth=60, missing=2, timer_hz=10e6, bits=32, first_tooth=0)]
    raw = sorted(teeth + [b for b in blocks if isinstance(b, B.AnalogBlock)], key=lambda b: b.time_s)
    pc = PipelineConfig.for_recording(RecordingInfo.from_metadata(tb.metadata()), kind="teeth",
                                      tdc_offset_deg=wheel.first_tooth_deg)
    ms = [b for b in run(coalesce(raw, 4.0), pc) if isinstance(b, B.CycleMetrics)]
    truth = {(k, c): (on, a) for k, c, on, a in tb.metadata()["test_point"]["knocks"]}
    assert len(ms) >= 24
    hits = [(m, truth[(m.cycle, m.cylinder)]) for m in ms if (m.cycle, m.cylinder) in truth]
    assert len(hits) >= 3 and all(math.isfinite(m.knock_onset_deg) for m, _ in hits)
    assert not any(math.isfinite(m.knock_onset_deg) for m in ms if (m.cycle, m.cylinder) not in truth)
    assert max(abs(m.knock_mapo_bar / a - 1.0) for m, (_, a) in hits) < 0.07


def test_rows_two_at_a_time_equal_each_row_alone():
    """knock_rows filters two rows side by side: every row's figures equal those of the row alone,
    to the bit, also next to a row without a band (speed not known, or too slow for the band)."""
    rng = np.random.default_rng(4)
    speeds = np.array([6000.0, 6300.0, np.nan, 9000.0, 12000.0, 300.0, 7000.0, 15000.0, 8000.0])
    rows = np.array([_trace_bar() + _burst_bar(rng.uniform(0.0, 2.0), rng.uniform(0.0, 20.0), v if v == v else 6e3)
                     + rng.normal(0.0, 0.01, TH.size) for v in speeds])
    step = float(TH[1] - TH[0])
    both = K.knock_rows(float(TH[0]), step, rows, speeds, F_HZ, 100e3)
    alone = np.vstack([K.knock_rows(float(TH[0]), step, rows[k:k + 1], speeds[k:k + 1], F_HZ, 100e3)
                       for k in range(len(rows))])
    np.testing.assert_array_equal(both, alone)
    assert np.isfinite(both[:, 0]).sum() >= 6 and np.isnan(both[2]).all()
