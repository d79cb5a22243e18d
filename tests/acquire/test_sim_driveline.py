"""The simulator's driveline: dual-mass-flywheel coupling (free play, two-stage spring, friction)."""

import dataclasses
import math

import numpy as np
import pytest

from crankpress.acquire.sim import dynamics as dyn
from crankpress.acquire.sim.config import SimConfig
from crankpress.acquire.sim.testbed import SimTestBed

#: Study engine "d": the default engine on a dual-mass flywheel.
DMF = {"mode_hz": 9.0, "lash_deg": 0.4, "stop_twist_deg": 2.9, "stop_stiffness_ratio": 8.0, "hysteresis_nm": 2.0}


def _params(**coupling):
    return SimTestBed(SimConfig().replace(coupling=coupling), cycles=1)._params


def _spring_reference(twist, k1, half_lash, stop, k2):
    """The piecewise spring in plain NumPy: free play, first stage, stop (``stop`` = 0: none)."""
    x = np.abs(twist)
    first = k1 * np.clip(x - half_lash, 0.0, None)
    if stop > 0.0:
        first = np.where(x > stop, k1 * (stop - half_lash) + k2 * (x - stop), first)
    return np.sign(twist) * first


@pytest.mark.parametrize("coupling", [
    {"lash_deg": 0.4},
    {"lash_deg": 0.4, "stop_twist_deg": 2.9, "stop_stiffness_ratio": 8.0},
    {"stop_twist_deg": 1.5, "stop_stiffness_ratio": 20.0},
    {"lash_deg": 1.0, "stop_twist_deg": 10.0, "stop_stiffness_ratio": 5.0, "mode_hz": 30.0},
])
def test_coupling_torque_is_the_piecewise_spring(coupling):
    p = _params(**coupling)
    k1 = p[dyn.P_K]
    half_lash = math.radians(coupling.get("lash_deg", 0.0) / 2)
    stop = half_lash + math.radians(coupling.get("stop_twist_deg", 0.0)) if "stop_twist_deg" in coupling else 0.0
    k2 = coupling.get("stop_stiffness_ratio", 10.0) * k1
    twist = np.radians(np.linspace(-15.0, 15.0, 3001))
    got = np.array([dyn.coupling_torque_nm(x, 0.0, p) for x in twist])
    np.testing.assert_allclose(got, _spring_reference(twist, k1, half_lash, stop, k2), rtol=1e-12, atol=1e-9)
    inside = np.abs(twist) < half_lash
    assert np.all(got[inside] == 0.0) and (half_lash == 0.0 or inside.sum() > 10)
    # viscous damping adds c * rate, whatever the twist
    c = p[dyn.P_C]
    assert dyn.coupling_torque_nm(0.03, 2.0, p) - dyn.coupling_torque_nm(0.03, 0.0, p) == pytest.approx(2.0 * c)


def test_hysteresis_opposes_the_twist_rate():
    p = _params(lash_deg=0.4, stop_twist_deg=2.9, hysteresis_nm=2.0)
    c = p[dyn.P_C]
    for twist in (-0.05, 0.0, 0.002, 0.04):
        spring = dyn.coupling_torque_nm(twist, 0.0, p)
        for rate in (-3.0, -0.5, 0.5, 3.0):  # well above the smoothing rate: the full friction
            fric = dyn.coupling_torque_nm(twist, rate, p) - spring - c * rate
            assert fric == pytest.approx(math.copysign(2.0, rate), rel=1e-6)
        small = dyn.HYSTERESIS_RATE_RAD_S  # at the smoothing rate: tanh(1) of it, a smooth sign
        fric = dyn.coupling_torque_nm(twist, small, p) - spring - c * small
        assert fric == pytest.approx(2.0 * math.tanh(1.0), rel=1e-9)


@pytest.mark.parametrize("load_nm", [0.0, 3.0, 10.0, 14.0, 20.0, 45.0, -12.0])
def test_static_twist_is_the_closed_form_of_the_spring(load_nm):
    p = _params(**DMF)
    k1, k2 = p[dyn.P_K], 8.0 * p[dyn.P_K]
    a, b = math.radians(0.2), math.radians(0.2 + 2.9)
    t = abs(load_nm)
    x = 0.0 if t == 0 else a + t / k1 if t <= k1 * (b - a) else b + (t - k1 * (b - a)) / k2
    expect = -math.copysign(x, load_nm)  # the dyno lags the engine that drives it
    got = dyn.static_twist_rad(-load_nm, p)
    assert got == pytest.approx(expect, abs=1e-12)
    assert dyn.coupling_torque_nm(got, 0.0, p) == pytest.approx(-load_nm, abs=1e-9)
    assert (abs(got) > b) == (t > k1 * (b - a))  # 20 and 45 N m sit on the stop, 14 N m below it


#: Per block field (count, sum, sum of squares) of the three recordings of the test below, taken when the
#: driveline and measurement options were added (where those equalled the simulator before them bit for
#: bit); the last bits of the simulator's floats depend on the CPU's libm, so they are compared to 1e-9.
REFERENCE = {
    'default': {
        'AnalogBlock.codes': (191952, 47394151.0, 89719129469.0),
        'CounterBlock.ticks': (2889, 11266700695322.0, 4.39389305757428e+22),
        'TruthEncoder.mark_deg': (360, 64620.0, 15486689.7627992),
        'TruthKinematics.alpha_rad_s2': (2881, -21.2075529253198, 783289088.584039),
        'TruthKinematics.omega_rad_s': (2881, 302036.30581095, 31692100.3287937),
        'TruthKinematics.t_s': (2881, 691.236441748532, 221.173616629845),
        'TruthPressure.pressure_bar': (8643, 17232.2132715583, 119098.387337689),
    },
    'four': {
        'AnalogBlock.codes': (62628, 25927135.0, 79630045185.0),
        'CounterBlock.ticks': (2889, 3325800397235.0, 3.82870972784187e+21),
        'TruthEncoder.mark_deg': (360, 64620.0, 15486689.7627992),
        'TruthKinematics.alpha_rad_s2': (2881, -727.342877867219, 236838177.816209),
        'TruthKinematics.omega_rad_s': (2881, 693715.044640943, 167039878.143356),
        'TruthKinematics.t_s': (2881, 300.703166452571, 41.8547931228665),
        'TruthPressure.pressure_bar': (11524, 30687.804538846, 292036.044601726),
    },
    'motored': {
        'AnalogBlock.codes': (96000, 59874097.0, 285210523741.0),
        'CounterBlock.ticks': (2167, 8730360811453.0, 3.51727477116564e+22),
        'TruthEncoder.mark_deg': (360, 64620.0, 15486689.7627992),
        'TruthKinematics.alpha_rad_s2': (2161, 65.869349176457, 555620215.048448),
        'TruthKinematics.omega_rad_s': (2161, 339495.811178, 53343059.659383),
        'TruthKinematics.t_s': (2161, 259.3108383029, 41.4972054944923),
        'TruthPressure.pressure_bar': (6483, 18173.4765949249, 172855.229803603),
    },
}


def _field_statistics(tb):
    """(count, sum, sum of squares) of every numeric array field of every block type, summed over blocks."""
    out = {}
    for b in tb.blocks():
        for f in dataclasses.fields(b):
            v = getattr(b, f.name)
            if isinstance(v, np.ndarray) and v.dtype.kind in "iuf":
                a = v.astype(np.float64).ravel()
                n, s, q = out.get(f"{type(b).__name__}.{f.name}", (0, 0.0, 0.0))
                out[f"{type(b).__name__}.{f.name}"] = (n + a.size, s + float(a.sum()), q + float((a * a).sum()))
    return out


def _assert_matches(got, ref):
    assert sorted(got) == sorted(ref)
    for key, (n, s, q) in ref.items():
        gn, gs, gq = got[key]
        integer = key in ("AnalogBlock.codes", "CounterBlock.ticks")  # rounded from floats: a code may flip
        assert gn == n, key
        assert abs(gs - s) <= (1e-3 * n if integer else 0.0) + 1e-9 * np.sqrt(n * q), (key, gs, s)
        assert gq == pytest.approx(q, rel=1e-6 if integer else 1e-9), key


def test_driveline_off_gives_todays_recordings():
    """With every new driveline and measurement option at 0, the blocks are those of the simulator
    before they existed (:data:`REFERENCE`), on three engines."""
    off = {"lash_deg": 0.0, "stop_twist_deg": 0.0, "hysteresis_nm": 0.0}
    base = SimConfig().replace(coupling=off)
    _assert_matches(_field_statistics(SimTestBed(base, speed_rpm=1000, load_nm=10, cycles=4, seed=4)),
                    REFERENCE["default"])
    four = base.replace(engine={"n_cylinders": 4, "firing_tdc_deg": (0.0, 180.0, 540.0, 360.0)},
                        adc={"channels": ("p_cyl1", "p_cyl4", "p_man")}, counters={"jitter_ns": 20.0},
                        coupling={"mode_hz": 30.0})
    _assert_matches(_field_statistics(SimTestBed(four, speed_rpm=2300, load_nm=25, cycles=4, seed=9)),
                    REFERENCE["four"])
    _assert_matches(_field_statistics(SimTestBed(base, speed_rpm=1500, cycles=3, seed=2, mode="motored")),
                    REFERENCE["motored"])
    changed = base.replace(combustion={"soc_mean_deg": -19.999})  # a change of 0.001 deg the comparison must see
    with pytest.raises(AssertionError):
        _assert_matches(_field_statistics(SimTestBed(changed, speed_rpm=1000, load_nm=10, cycles=4, seed=4)),
                        REFERENCE["default"])


def _run(cfg, rpm, load, cycles=40, seed=1):
    tb = SimTestBed(cfg, speed_rpm=rpm, load_nm=load, cycles=cycles, seed=seed, keep_driveline=True)
    kin = [b for b in tb.blocks() if type(b).__name__ == "TruthKinematics"]
    return tb, tb.truth_driveline(), kin


@pytest.mark.slow
@pytest.mark.parametrize("rpm, load, on_stop_min", [(1000.0, 10.0, 0.05), (1500.0, 20.0, 0.1)])
def test_dual_mass_flywheel_twist_crosses_lash_and_stop_and_energy_balances(rpm, load, on_stop_min):
    tb, d, kin = _run(SimConfig().replace(coupling=DMF), rpm, load)
    twist_deg = -np.degrees(d["twist_rad"])  # positive: the engine ahead of the dyno it drives
    in_lash = np.abs(twist_deg) <= 0.2
    on_stop = np.abs(twist_deg) > 0.2 + 2.9
    assert np.mean(on_stop) > on_stop_min
    if rpm == 1000.0:  # the firing order shakes the soft stage through its free play
        assert np.mean(in_lash) > 0.01 and twist_deg.min() < -0.2
    # energy: the brake torque is the load less what the coupling dissipates (damping, friction)
    p = tb._params
    x, r = d["twist_rad"][::4], d["twist_rate_rad_s"][::4]
    lost = np.array([dyn.coupling_torque_nm(a, b, p) - dyn.coupling_torque_nm(a, 0.0, p) for a, b in zip(x, r)])
    lost_nm = np.mean(lost * r) / (rpm * math.pi / 30.0)
    brake = d["dyno_torque_nm"].mean()
    assert abs(brake / load - 1.0) < 0.02  # the bound of the linear coupling's balance test
    assert abs((brake + lost_nm) / load - 1.0) < 0.005
    t = np.concatenate([b.t_s for b in kin])
    mean_rpm = (t.size - 1) / (t[-1] - t[0]) / 6.0
    assert abs(mean_rpm / rpm - 1.0) < 0.001


@pytest.mark.slow
def test_dual_mass_flywheel_rk4_step_converges():
    """The friction's smooth sign and the spring's corners keep the default step accurate: over the
    first 0.5 s the twist agrees with a halved step within a thousandth of a degree (beyond, the stop's impacts
    make the motion sensitive to its start, as a real one is)."""
    out = []
    for step in (20e-6, 10e-6):
        cfg = SimConfig().replace(coupling=DMF, crank_train={"step_s": step}, dyno={"preroll_s": 0.0})
        _, d, _ = _run(cfg, 1000.0, 20.0, cycles=5)
        tt = np.arange(0.0, 0.5, 1e-4)
        out.append(np.degrees(np.interp(tt, d["t_s"], d["twist_rad"])))
    assert np.ptp(out[1]) > 5.0  # it swings across the free play and onto the stop
    assert np.max(np.abs(out[0] - out[1])) < 1e-3  # deg; the encoder marks err by 0.03 deg


def _speed_amplitude_rpm(cfg, f_hz, rpm=1000.0, cycles=40):
    """Amplitude of the truth crank speed's line at ``f_hz`` (Hann-windowed spectrum), rpm."""
    kin = [b for b in SimTestBed(cfg, speed_rpm=rpm, load_nm=10.0, cycles=cycles, seed=3).blocks()
           if type(b).__name__ == "TruthKinematics"]
    t = np.concatenate([b.t_s for b in kin])
    om = np.concatenate([b.omega_rad_s for b in kin])
    tu = np.arange(t[0], t[-1], 1 / 2000.0)
    x = np.interp(tu, t, om) * 30.0 / np.pi
    w = np.hanning(x.size)
    spec = np.abs(np.fft.rfft((x - x.mean()) * w)) * 2.0 / w.sum()
    return spec[np.argmin(np.abs(np.fft.rfftfreq(x.size, 1 / 2000.0) - f_hz))]


def test_damper_parameters_follow_its_mode():
    cfg = SimConfig().replace(damper={"inertia_kg_m2": 0.01, "mode_hz": 25.0, "damping_ratio": 0.05})
    p = SimTestBed(cfg, cycles=1)._params
    assert p[dyn.P_KR] == pytest.approx((2 * math.pi * 25.0) ** 2 * 0.01)
    assert p[dyn.P_CR] == pytest.approx(2 * 0.05 * math.sqrt(p[dyn.P_KR] * 0.01))
    assert SimTestBed(cycles=1)._params[dyn.P_JR] == 0.0  # no damper by default


@pytest.mark.slow
def test_damper_tuned_to_the_firing_order_halves_its_speed_ripple():
    """A 0.01 kg m^2 ring (8 % of J0) tuned to 25 Hz, the firing order of the three-cylinder at
    1000 rpm: the crank speed's 25 Hz line drops from 41 to 22 rpm (measured)."""
    base = _speed_amplitude_rpm(SimConfig(), 25.0)
    damped = _speed_amplitude_rpm(
        SimConfig().replace(damper={"inertia_kg_m2": 0.01, "mode_hz": 25.0, "damping_ratio": 0.05}), 25.0)
    assert 30.0 < base < 55.0
    assert damped / base < 0.7


def _coupling_torque_on_engine_nm(tb, d):
    """From the dynamometer's side: ``J_d alpha_d = -T_c - T_dyno`` on the recorded steps."""
    alpha = np.gradient(d["dyno_speed_rad_s"], tb._h)
    return -(tb.config.dyno.j_kg_m2 * alpha + d["dyno_torque_nm"])


@pytest.mark.slow
def test_clutch_caps_the_coupling_torque_and_slips_only_there():
    free, d_free, _ = _run(SimConfig(), 1000.0, 10.0, cycles=20)
    assert _coupling_torque_on_engine_nm(free, d_free).min() < -35.0  # the firing peaks pass 20 N m
    tb, d, kin = _run(SimConfig().replace(coupling={"clutch_capacity_nm": 20.0}), 1000.0, 10.0, cycles=20)
    tc = _coupling_torque_on_engine_nm(tb, d)
    assert tc.min() == pytest.approx(-20.0, abs=0.05) and tc.max() < 20.0
    slipping = np.diff(d["slip_rad"]) != 0.0
    assert 0.1 < slipping.mean() < 0.9
    assert np.all(np.abs(tc[1:][slipping] + 20.0) < 0.05)  # slips only at the capacity ...
    assert np.all(np.diff(d["slip_rad"]) <= 0.0)  # ... and only with the engine ahead
    # the engine outruns the dynamometer by the slip rate
    t = np.concatenate([b.t_s for b in kin])
    slip_rpm = -(d["slip_rad"][-1] - d["slip_rad"][0]) / (d["t_s"][-1] - d["t_s"][0]) * 30.0 / math.pi
    engine_rpm = (t.size - 1) / (t[-1] - t[0]) / 6.0
    assert slip_rpm > 3.0 and engine_rpm == pytest.approx(1000.0 + slip_rpm, abs=0.5)


def test_clutch_below_the_load_or_without_damping_is_refused():
    from crankpress.acquire.sim.config import SimConfigError
    from crankpress.acquire.sources import SourceError

    with pytest.raises(SourceError, match=r"coupling\.clutch_capacity_nm = 8 N m cannot hold the brake torque"):
        SimTestBed(SimConfig().replace(coupling={"clutch_capacity_nm": 8.0}), load_nm=10.0, cycles=1)
    with pytest.raises(SimConfigError, match=r"coupling\.clutch_capacity_nm needs a damped coupling"):
        SimConfig.from_dict({"coupling": {"clutch_capacity_nm": 50.0, "damping_ratio": 0.0}})


def test_everything_on_at_once_on_a_four_cylinder_short_recording():
    """DMF, clutch, damper, misfires, thermal shock and an eccentric disc together, on another engine."""
    cfg = SimConfig().replace(
        engine={"n_cylinders": 4, "firing_tdc_deg": (0.0, 180.0, 540.0, 360.0), "bore_m": 0.0805, "stroke_m": 0.0882,
                "conrod_m": 0.1436},
        adc={"channels": ("p_cyl1", "p_cyl2", "p_cyl3", "p_cyl4", "p_man")},
        coupling={**DMF, "mode_hz": 12.0, "clutch_capacity_nm": 200.0},
        damper={"inertia_kg_m2": 0.008, "mode_hz": 280.0},
        combustion={"misfire_every": 2, "partial_burn_probability": 0.2},
        pressure_sensor={"thermal_shock_bar": 0.3}, encoder={"eccentricity_deg": 0.02})
    tb, d, kin = _run(cfg, 2600.0, 40.0, cycles=4, seed=8)
    t = np.concatenate([b.t_s for b in kin])
    assert abs((t.size - 1) / (t[-1] - t[0]) / 6.0 / 2600.0 - 1.0) < 0.002
    assert np.all(np.isfinite(d["twist_rad"])) and np.ptp(d["slip_rad"]) == 0.0  # 200 N m holds once running
    misfires = tb.metadata()["test_point"]["misfires"]
    assert misfires and all(c == 1 and k % 2 == 0 for k, c in misfires)
