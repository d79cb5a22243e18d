"""Misfire from crank kinematics alone against the simulator's misfires (metadata and TruthCycle)."""

import numpy as np
import pytest

from crankpress.acquire.sim.testbed import SimTestBed
from crankpress.cli.study import sim_config
from crankpress.process.misfire import (
    MisfireConfig,
    misfire_flush,
    misfire_init,
    misfire_lines,
    misfire_step,
    pressure_agreement,
)
from crankpress.process.pipeline import PipelineConfig, run
from crankpress.recording import blocks as B
from crankpress.recording.info import RecordingInfo

pytestmark = pytest.mark.slow


def _record(engine, rpm, load, cycles=200, seed=5):
    """Raw blocks of a simulated test point with random and periodic misfires, its misfires
    ((cycle, cylinder) from the metadata) and the pipeline's derived blocks (pressure processed:
    the firing TDC from the pressure, as `crankpress process` finds it)."""
    cfg = sim_config(engine).replace(combustion={"misfire_probability": 0.02, "misfire_every": 7})
    bed = SimTestBed(cfg, speed_rpm=rpm, load_nm=load, cycles=cycles, seed=seed)
    raw = list(bed.blocks())
    truth = {(int(k), int(c)) for k, c in bed.metadata()["test_point"]["misfires"]}
    assert truth == {(t.cycle, t.cylinder) for t in raw if isinstance(t, B.TruthCycle) and t.heat_j == 0.0}
    adc = next(b for b in raw if isinstance(b, B.AnalogBlock))
    info = RecordingInfo.from_metadata(bed.metadata(), ["/raw/encoder/rev", "/raw/encoder/deg", "/raw/adc"],
                                       analog_channels=[c.name for c in adc.channels], path=f"sim {engine}")
    derived = list(run(raw, PipelineConfig.for_recording(info)))
    return truth, derived


# engine c at 2000 rpm: its driveline mode made the warm-up learn the misfires (71 % found before
# the firings after a misfire were rated against their own distance's statistics)
@pytest.fixture(scope="module", params=[("default", 1500.0, 15.0), ("c", 1250.0, 20.0), ("c", 2000.0, 20.0)],
                ids=["default", "c", "c-2000rpm"])
def point(request):
    return _record(*request.param)


def test_misfires_found_and_fired_cycles_left_alone(point):
    truth, derived = point
    checks = [b for b in derived if isinstance(b, B.MisfireCheck)]
    rated = [c for c in checks if c.misfire != B.MisfireClass.UNRATED]
    assert len(rated) > 400 and len(checks) - len(rated) <= 9  # three cycles unrated at the start
    found = {(c.cycle, c.cylinder) for c in rated if c.misfire == B.MisfireClass.MISFIRE}
    misfired = [c for c in rated if (c.cycle, c.cylinder) in truth]
    fired = [c for c in rated if (c.cycle, c.cylinder) not in truth]
    assert len(misfired) >= 25
    detected = sum((c.cycle, c.cylinder) in found for c in misfired) / len(misfired)
    false_alarms = sum((c.cycle, c.cylinder) in found for c in fired)
    assert detected >= 0.97 and false_alarms <= 1
    # the roughness separates: fired firings about 1, misfires several times the threshold's margin
    assert np.median([abs(c.roughness) for c in fired]) < 1.0
    assert np.median([c.roughness for c in misfired]) > 1.5 * rated[0].threshold


def test_the_pressure_agreement_is_the_truths(point):
    """The measured pressure's misfires among the rated firings are the simulator's, and the false alarms
    and misses it counts are the ratings the truth contradicts (on engine c too, whose mode is not the
    default's), and the summary line says them."""
    truth, derived = point
    checks = [b for b in derived if isinstance(b, B.MisfireCheck)]
    burnt = {(m.cylinder, m.firing_tdc_deg): m.combustion for m in derived if isinstance(m, B.CycleMetrics)}
    agree = pressure_agreement(checks, burnt)
    assert sorted(agree) == [1, 2, 3]
    for cyl, (compared, burnt_none, partial, false_alarms, missed) in agree.items():
        rated = [c for c in checks if c.cylinder == cyl and c.misfire != B.MisfireClass.UNRATED
                 and (cyl, c.firing_tdc_deg) in burnt]
        assert compared == len(rated) > 100
        assert burnt_none == sum((c.cycle, cyl) in truth for c in rated)
        assert false_alarms == sum(c.misfire == B.MisfireClass.MISFIRE and (c.cycle, cyl) not in truth for c in rated)
        assert missed == sum(c.misfire == B.MisfireClass.FIRED and (c.cycle, cyl) in truth for c in rated)
        assert partial == 0  # the simulator burnt every cycle whole or not at all here
    assert sum(a[1] for a in agree.values()) >= 25
    line = next(x for x in misfire_lines(checks, burnt) if "cylinder 1:" in x)
    c1 = agree[1]
    assert line.endswith(f"; the measured pressure: {c1[1]} misfires in {c1[0]} compared, "
                         f"{c1[3]} false alarm{'' if c1[3] == 1 else 's'}, {c1[4]} missed")
    assert "measured pressure" not in misfire_lines(checks)[0]  # without the pressure: the ratings alone


def test_partial_burns_rated_misfires_are_counted_apart():
    """A four-cylinder (firing order 1-3-4-2, index 143.7 deg after TDC, no manifold channel) with
    misfires and partial burns at 3200 rpm: the partial burns the kinematics rate misfires are counted
    apart from the false alarms, against the simulator's heat release of each cycle."""
    cfg = sim_config("default").replace(
        engine={"n_cylinders": 4, "firing_tdc_deg": [0.0, 540.0, 180.0, 360.0], "bore_m": 0.081,
                "stroke_m": 0.0776, "conrod_m": 0.140, "compression_ratio": 11.5},
        combustion={"misfire_probability": 0.03, "partial_burn_probability": 0.05},
        encoder={"index_angle_deg": 143.7}, adc={"channels": ["p_cyl1", "p_cyl2", "p_cyl3", "p_cyl4"]})
    bed = SimTestBed(cfg, speed_rpm=3200.0, load_nm=40.0, cycles=120, seed=4)
    raw = list(bed.blocks())
    heat = {(t.cycle, t.cylinder): t.heat_j for t in raw if isinstance(t, B.TruthCycle)}
    full = np.median([h for h in heat.values() if h > 0])
    adc = next(b for b in raw if isinstance(b, B.AnalogBlock))
    info = RecordingInfo.from_metadata(bed.metadata(), ["/raw/encoder/rev", "/raw/encoder/deg", "/raw/adc"],
                                       analog_channels=[c.name for c in adc.channels], path="sim four")
    derived = list(run(raw, PipelineConfig.for_recording(info)))
    checks = [b for b in derived if isinstance(b, B.MisfireCheck)]
    burnt = {(m.cylinder, m.firing_tdc_deg): m.combustion for m in derived if isinstance(m, B.CycleMetrics)}
    agree = pressure_agreement(checks, burnt)
    assert sorted(agree) == [1, 2, 3, 4]
    rated = [c for c in checks if c.misfire == B.MisfireClass.MISFIRE and (c.cylinder, c.firing_tdc_deg) in burnt]
    partly = [c for c in rated if 0 < heat[(c.cycle, c.cylinder)] < 0.8 * full]
    assert sum(a[2] for a in agree.values()) == len(partly) >= 5
    assert sum(a[1] for a in agree.values()) == sum(
        heat[(c.cycle, c.cylinder)] == 0 for c in checks if c.misfire != B.MisfireClass.UNRATED
        and (c.cylinder, c.firing_tdc_deg) in burnt)
    assert f"{agree[1][2]} partial burn" in next(x for x in misfire_lines(checks, burnt) if "cylinder 1:" in x) \
        or agree[1][2] == 0


def test_chunk_size_invariant(point):
    _, derived = point
    kin = [b for b in derived if isinstance(b, B.Kinematics)]
    whole = [b for b in derived if isinstance(b, B.MisfireCheck)]
    rng = np.random.default_rng(1)
    pieces = []
    for b in kin:  # the same kinematics cut at random places
        cuts = np.sort(rng.choice(np.arange(1, len(b)), size=7, replace=False))
        for lo, hi in zip(np.r_[0, cuts], np.r_[cuts, len(b)]):
            pieces.append(B.Kinematics(b.segment, b.first_index + int(lo), b.step_deg, b.frame_offset_deg,
                                       b.t_s[lo:hi], b.omega_rad_s[lo:hi], b.alpha_rad_s2[lo:hi],
                                       b.omega_raw_rad_s[lo:hi], b.alpha_raw_rad_s2[lo:hi], float(b.t_s[lo])))
    state = misfire_init(MisfireConfig(firing_tdc_deg=(0.0, 240.0, 480.0)))
    again = []
    for p in pieces:
        state, out = misfire_step(state, p)
        again += out
    again += misfire_flush(state)[1]
    assert [(c.cycle, c.cylinder, c.misfire) for c in again] == [(c.cycle, c.cylinder, c.misfire) for c in whole]
    np.testing.assert_array_equal([c.roughness for c in again], [c.roughness for c in whole])


def test_too_short_a_warm_up_is_refused():
    with pytest.raises(ValueError, match="warmup_firings = 5 is too few"):
        MisfireConfig(warmup_firings=5)


def test_process_writes_the_checks_and_info_counts_misfires_per_cylinder(tmp_path, capsys):
    from crankpress.acquire.capture import record
    from crankpress.cli import main
    from crankpress.process.dataset import load_misfires

    cfg = sim_config("default").replace(combustion={"misfire_every": 4})
    bed = SimTestBed(cfg, speed_rpm=1500.0, load_nm=15.0, cycles=120, seed=3)
    record(bed, tmp_path / "run.mcap", progress=False)
    capsys.readouterr()
    assert main(["process", str(tmp_path / "run.mcap"), "-o", str(tmp_path / "p.mcap")]) == 0
    processed = capsys.readouterr().out
    table = load_misfires(tmp_path / "p.mcap")
    rated = {(int(k), int(c)) for k, c, m in zip(table.cycle, table.cylinder, table.misfire)
             if m != B.MisfireClass.UNRATED}
    truth = {(int(k), int(c)) for k, c in bed.metadata()["test_point"]["misfires"]} & rated
    assert len(truth) >= 25 and set(table.misfires()) == truth  # cylinder 1 every fourth cycle, nothing else
    capsys.readouterr()
    assert main(["info", str(tmp_path / "p.mcap")]) == 0
    text = capsys.readouterr().out
    n1 = sum(1 for k, c in rated if c == 1)
    assert f"cylinder 1: {len(truth)} misfires in {n1} firings rated" in text
    assert "cylinder 2: 0 misfires" in text and "cylinder 3: 0 misfires" in text
    assert "misfires from the crank kinematics:" in processed  # and `process` says the same
    assert f"cylinder 1: {len(truth)} misfires in {n1} firings rated" in processed
    from crankpress.recording.reader import open_recording

    burnt1 = {b.cycle for _, _, b in open_recording(tmp_path / "p.mcap").iter_messages(["/derived/cycles"])
              if isinstance(b, B.CycleMetrics) and b.cylinder == 1}
    compared = {k for k, c in rated if c == 1} & burnt1  # the last firing rated has no pressure cycle
    assert len(compared) >= n1 - 2
    said = (f"the measured pressure: {len(truth & {(k, 1) for k in compared})} misfires in {len(compared)} "
            "compared, 0 false alarms, 0 missed")
    assert said in " ".join(processed.split()) and said in " ".join(text.split())


def test_a_recording_too_short_for_the_fit_hands_every_firing_on_unrated(point):
    _, derived = point
    kin = [b for b in derived if isinstance(b, B.Kinematics)][:1]  # the first 785-1570 deg: a few firings
    cfg = MisfireConfig()
    state, out = misfire_step(misfire_init(cfg), kin[0])
    assert out == []  # held for the warm-up
    state, out = misfire_flush(state)
    assert 2 <= len(out) < cfg.min_warmup_firings
    assert all(c.misfire == B.MisfireClass.UNRATED and np.isnan(c.roughness) for c in out)


def test_no_false_alarm_on_a_recording_without_misfires():
    bed = SimTestBed(sim_config("c"), speed_rpm=1500.0, load_nm=15.0, cycles=150, seed=11)
    raw = list(bed.blocks())
    adc = next(b for b in raw if isinstance(b, B.AnalogBlock))
    info = RecordingInfo.from_metadata(bed.metadata(), ["/raw/encoder/rev", "/raw/encoder/deg", "/raw/adc"],
                                       analog_channels=[c.name for c in adc.channels], path="sim c")
    checks = [b for b in run(raw, PipelineConfig.for_recording(info)) if isinstance(b, B.MisfireCheck)]
    rated = [c for c in checks if c.misfire != B.MisfireClass.UNRATED]
    assert len(rated) > 400 and not [c for c in rated if c.misfire == B.MisfireClass.MISFIRE]
    assert 0.7 < np.std([c.roughness for c in rated]) < 1.5  # the roughness is in units of the fired scatter


def test_an_unevenly_firing_v_twin_rates_each_firing_over_its_own_interval():
    """A V-twin at 0 / 270 deg fires 270 then 450 deg apart. Over 720 / n = 360 deg from each firing TDC,
    cylinder 2's window (270 .. 630) left out its last 90 deg of slowing and cylinder 1's (0 .. 360) held
    the start of cylinder 2's: 35 of 37 misfires found here (33 of 39 with seed 6), and 5 false alarms
    in 100 cycles at 3 % random misfires (`crankpress process`), none on an even twin. Over each firing's
    own interval to the next firing TDC: 37 of 37 (and 2 false alarms, each the cylinder-1 firing right
    after a cylinder-2 misfire, until the samples were of equal angle: test below)."""
    from crankpress.acquire.sim.config import SimConfig

    cfg = SimConfig().replace(engine={"n_cylinders": 2, "firing_tdc_deg": (0.0, 270.0)},
                              adc={"channels": ("p_cyl1", "p_cyl2", "p_man")},
                              combustion={"misfire_probability": 0.02, "misfire_every": 7})
    bed = SimTestBed(cfg, speed_rpm=1500, load_nm=15, cycles=200, seed=5)
    raw = list(bed.blocks())
    truth = {(int(k), int(c)) for k, c in bed.metadata()["test_point"]["misfires"]}
    adc = next(b for b in raw if isinstance(b, B.AnalogBlock))
    info = RecordingInfo.from_metadata(bed.metadata(), ["/raw/encoder/rev", "/raw/encoder/deg", "/raw/adc"],
                                       analog_channels=[c.name for c in adc.channels], path="sim V-twin")
    derived = run(raw, PipelineConfig.for_recording(info))
    rated = [b for b in derived if isinstance(b, B.MisfireCheck) and b.misfire != B.MisfireClass.UNRATED]
    assert len(rated) > 380
    found = {(c.cycle, c.cylinder) for c in rated if c.misfire == B.MisfireClass.MISFIRE}
    misfired = [c for c in rated if (c.cycle, c.cylinder) in truth]
    assert len(misfired) >= 25
    assert sum((c.cycle, c.cylinder) in found for c in misfired) / len(misfired) >= 0.97
    assert sum((c.cycle, c.cylinder) in found for c in rated if (c.cycle, c.cylinder) not in truth) <= 2


def _uneven(tdc, rpm, load, cycles, seed):
    """Rated checks, the simulator's misfires and the roughness of each rated firing of an engine firing at
    ``tdc`` (random and periodic misfires of cylinder 1)."""
    from crankpress.acquire.sim.config import SimConfig

    n = len(tdc)
    cfg = SimConfig().replace(engine={"n_cylinders": n, "firing_tdc_deg": tuple(tdc)},
                              adc={"channels": tuple(f"p_cyl{c + 1}" for c in range(n)) + ("p_man",)},
                              combustion={"misfire_probability": 0.02, "misfire_every": 7})
    bed = SimTestBed(cfg, speed_rpm=rpm, load_nm=load, cycles=cycles, seed=seed)
    raw = list(bed.blocks())
    truth = {(int(k), int(c)) for k, c in bed.metadata()["test_point"]["misfires"]}
    adc = next(b for b in raw if isinstance(b, B.AnalogBlock))
    info = RecordingInfo.from_metadata(bed.metadata(), ["/raw/encoder/rev", "/raw/encoder/deg", "/raw/adc"],
                                       analog_channels=[c.name for c in adc.channels], path="sim uneven")
    checks = sorted((b for b in run(raw, PipelineConfig.for_recording(info)) if isinstance(b, B.MisfireCheck)),
                    key=lambda c: c.firing_tdc_deg)
    return [c for c in checks if c.misfire != B.MisfireClass.UNRATED], truth


@pytest.mark.parametrize("tdc, rpm, load, cycles, seed, neighbours", [
    ((0.0, 270.0), 1500.0, 15.0, 400, 6, 4),  # a V-twin: 70 of 72 found, 4 false alarms before
    ((0.0, 315.0), 1500.0, 15.0, 400, 5, 5),  # a 45 deg V-twin: 5 false alarms before
    ((0.0, 90.0, 240.0, 330.0, 480.0, 570.0), 1500.0, 15.0, 200, 5, 0),  # an odd-fire V6 (90 / 150 deg)
], ids=["v-twin-90", "v-twin-45", "odd-fire-v6"])
def test_uneven_firing_a_misfire_is_not_read_in_the_next_firing(tdc, rpm, load, cycles, seed, neighbours):
    """With two equal halves of unequal intervals (135 and 225 deg on the 0 / 270 V-twin) the predictor, common
    to every firing, meant another angle by each lag: a misfire of cylinder 2 (the 450 deg interval) read
    3.4-4.8 and the fired cylinder-1 firing after it 7-10, rated a misfire instead (``neighbours`` such false
    alarms here before). With samples of one crank angle (90 deg: 3 and 5 of them) every misfire is found and
    no fired firing is rated one; the roughness separates them by a margin."""
    rated, truth = _uneven(tdc, rpm, load, cycles, seed)
    found = {(c.cycle, c.cylinder) for c in rated if c.misfire == B.MisfireClass.MISFIRE}
    misfired = [c for c in rated if (c.cycle, c.cylinder) in truth]
    fired = [c for c in rated if (c.cycle, c.cylinder) not in truth]
    assert len(misfired) >= 30 and len({c.cylinder for c in misfired}) == len(tdc) >= 2  # every cylinder misfires
    assert {(c.cycle, c.cylinder) for c in misfired} <= found  # every misfire found
    assert not found - truth  # no false alarm: before, the firing after a misfire of the long interval
    assert max(c.roughness for c in fired) < 0.9 * rated[0].threshold < 1.1 * rated[0].threshold < \
        min(c.roughness for c in misfired)
