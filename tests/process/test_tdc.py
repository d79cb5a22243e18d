"""Motored mode of the simulator and `crankpress tdc`: the index-to-TDC angle from motored cycles."""

import math
import re
import subprocess
import sys

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from crankpress.acquire.capture import record
from crankpress.acquire.sim import combustion as cb
from crankpress.acquire.sim.config import SimConfig
from crankpress.acquire.sim.motored import GAMMA_300K, GAMMA_SLOPE_PER_K, motored_closed_pressure_bar
from crankpress.acquire.sim.testbed import SimTestBed
from crankpress.cli import main
from crankpress.engine_description import set_tdc_offset_text as set_tdc_offset
from crankpress.recording.reader import open_recording

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

#: A smaller three-cylinder engine than the simulator's default (999 cc, 71.9 x 82 mm).
OTHER_ENGINE = {"engine": {"bore_m": 0.0719, "stroke_m": 0.082, "conrod_m": 0.1375, "compression_ratio": 10.5},
                "crank_train": {"j0_kg_m2": 0.09}}


# ---- the simulator's motored cycle --------------------------------------------------------------
def _reference_closed_phase(geom, mot, r_gas, theta_deg, speed_rpm, p_ivc_bar, p_cc_bar):
    """The same first law (Woschni heat loss, blow-by, gamma(T)) written independently, by scipy."""
    omega = speed_rpm * math.pi / 30.0
    sp = 2.0 * geom.stroke_m * speed_rpm / 60.0
    cd_a = mot.blowby_discharge_coefficient * mot.blowby_area_mm2 * 1e-6

    def rhs(th_rad, y):
        t, m = y
        th = math.degrees(th_rad)
        v = float(geom.cylinder_volume_m3(th))
        dv = float(geom.dvolume_dtheta_m3_per_rad(th))
        p = m * r_gas * t / v
        g = min(max(GAMMA_300K - GAMMA_SLOPE_PER_K * (t - 300.0), 1.30), 1.40)
        h = mot.heat_transfer_scale * 3.26 * geom.bore_m ** -0.2 * (p / 1e3) ** 0.8 * t ** -0.55 * (
            mot.woschni_c1 * sp) ** 0.8
        area = 2.0 * geom.piston_area_m2 + math.pi * geom.bore_m * v / geom.piston_area_m2
        dq = h * area * (mot.wall_temperature_k - t) / omega
        dm_out = 0.0  # the rings leak out only (none back in while below the crankcase pressure)
        if p > p_cc_bar * 1e5:
            pr = max(p_cc_bar * 1e5 / p, (2.0 / (g + 1.0)) ** (g / (g - 1.0)))  # choked below critical
            psi = math.sqrt(2 * g / (g - 1) * (pr ** (2 / g) - pr ** ((g + 1) / g)))
            dm_out = cd_a * p / math.sqrt(r_gas * t) * psi / omega
        return [(-p * dv + dq - r_gas * t * dm_out) / (m * r_gas / (g - 1.0)), -dm_out]

    th = np.radians(theta_deg)
    t0 = mot.ivc_temperature_k
    m0 = p_ivc_bar * 1e5 * float(geom.cylinder_volume_m3(theta_deg[0])) / (r_gas * t0)
    sol = solve_ivp(rhs, (th[0], th[-1]), [t0, m0], t_eval=th, rtol=1e-10, atol=[1e-8, 1e-14], method="DOP853")
    t, m = sol.y
    return m * r_gas * t / geom.cylinder_volume_m3(theta_deg) * 1e-5


def test_motored_kernel_matches_a_scipy_integration_of_the_first_law():
    cfg = SimConfig().replace(**OTHER_ENGINE, motored={"wall_temperature_k": 450.0, "blowby_area_mm2": 0.8})
    geom, mot = cfg.engine.geometry(), cfg.motored
    theta = np.arange(-140.0, 140.0 + 1e-9, 0.1)
    p = motored_closed_pressure_bar(geom, mot, 287.0, theta, 1300.0, 0.95, 1.0)
    p_ref = _reference_closed_phase(geom, mot, 287.0, theta, 1300.0, 0.95, 1.0)
    assert np.max(np.abs(p - p_ref) / p_ref) < 1e-7
    # without losses the trace is symmetric about TDC; with them the peak comes first
    lossless = motored_closed_pressure_bar(geom, mot.__class__(heat_transfer_scale=0.0, blowby_area_mm2=0.0),
                                           287.0, theta, 1300.0, 0.95, 1.0)
    i0 = int(np.argmin(np.abs(theta)))
    assert np.max(np.abs(lossless[i0 - 600:i0 + 1] - lossless[i0:i0 + 601][::-1])) < 1e-9 * lossless.max()
    assert np.argmax(p) < i0


@pytest.mark.parametrize("overrides", [{}, OTHER_ENGINE], ids=["default engine", "other engine"])
def test_motored_loss_angle_is_realistic_and_grows_at_lower_speed(overrides):
    cfg = SimConfig().replace(**overrides)
    theta = cb.local_angle_table_deg(cfg.combustion.table_step_deg)
    loss = {}
    for rpm in (1000.0, 2000.0):
        trace = cb.motored_trace_bar(cfg.engine.geometry(), cfg.gas_exchange, cfg.motored, theta, rpm, 1.0)
        loss[rpm] = -float(cb.cycle_metrics(cfg.engine.geometry(), theta, trace)["theta_pmax_deg"][0])
    assert 0.4 <= loss[2000.0] < loss[1000.0] <= 1.3  # Pmax before TDC by the literature's loss angles


def test_motored_test_bed_is_driven_by_the_dyno(tmp_path):
    (tmp_path / "bed.toml").write_text("[combustion]\nmotored = true\n")
    bed = SimTestBed.from_options(config=tmp_path / "bed.toml", rpm=1500.0, cycles=2, sample_rate=20e3)
    assert bed.mode == "motored" and bed.load_nm < 0.0  # brake torque negative: the dyno drives
    md = bed.metadata()
    assert md["test_point"]["mode"] == "motored" and md["simulator"]["combustion"]["motored"] is True
    # the brake torque is the indicated (negative, losses + pumping) minus the friction torque
    g = bed.geometry
    indicated = md["test_point"]["imep_net_bar"] * 1e5 * g.displacement_m3 / (4 * math.pi)
    assert bed.load_nm == pytest.approx(indicated - md["test_point"]["friction_torque_nm"], rel=1e-12)
    assert md["test_point"]["imep_net_bar"] < 0.0
    record(bed, tmp_path / "m.mcap", progress=False)
    rec = open_recording(tmp_path / "m.mcap")
    truth = rec.blocks("/truth/cycles")
    assert truth and all(t.heat_j == 0.0 and -1.3 < t.theta_pmax_deg < -0.3 for t in truth)
    speed_rpm = np.concatenate([k.omega_rad_s for k in rec.blocks("/truth/kinematics")]) * 30 / math.pi
    assert abs(speed_rpm.mean() - 1500.0) < 15.0  # held at the set point by the dyno


# ---- crankpress tdc ------------------------------------------------------------------------------
def _record_motored(path, phi_deg, rpm, overrides=(), seed=1):
    cfg = SimConfig().replace(encoder={"index_angle_deg": phi_deg}, **dict(overrides))
    (path.parent / f"{path.stem}.toml").write_text(cfg.to_toml())
    assert main(["record", "--config", str(path.parent / f"{path.stem}.toml"), "--motored", "--rpm", str(rpm),
                 "--cycles", "12", "--seed", str(seed), "--sample-rate", "25000", "-o", str(path), "-q"]) == 0


def _tdc_cli(*args):
    return subprocess.run([sys.executable, "-m", "crankpress", "tdc", *map(str, args)], capture_output=True,
                          text=True, timeout=600)


@pytest.fixture(scope="module")
def motored(tmp_path_factory):
    d = tmp_path_factory.mktemp("tdc")
    cases = {"a": (-1.2, 1000.0, {}), "b": (0.4, 2000.0, OTHER_ENGINE), "c": (1.9, 1000.0, OTHER_ENGINE)}
    for name, (phi, rpm, over) in cases.items():
        _record_motored(d / f"{name}.mcap", phi, rpm, over)
    return d, cases


@pytest.mark.slow
def test_tdc_finds_the_index_angle_within_0p1_deg(motored):
    d, cases = motored
    # case c goes through a user's engine description: its other lines and comments survive
    user = ("# my engine\n[engine]\nname = \"test engine\"   # three cylinders\nbore_mm = 71.9\nstroke_mm = 82.0\n"
            "conrod_mm = 137.5\ncompression_ratio = 10.5\n"
            "tdc_offset_deg = 0.0   # to be measured\n\n[operating_point]\nspeed_rpm = 1000.0\n")
    (d / "user.toml").write_text(user)
    for name, (phi, _rpm, _over) in cases.items():
        extra = ["--engine", d / "user.toml"] if name == "c" else []
        r = _tdc_cli(d / f"{name}.mcap", *extra, "-o", d / f"{name}_engine.toml")
        assert r.returncode == 0, r.stderr
        assert "thermodynamic loss angle" in r.stdout and "curve symmetry" in r.stdout
        found = tomllib.loads((d / f"{name}_engine.toml").read_text())["engine"]["tdc_offset_deg"]
        assert abs(found - phi) < 0.1, (name, found, phi, r.stdout)
    out = (d / "c_engine.toml").read_text()
    assert out == user.replace("tdc_offset_deg = 0.0", f"tdc_offset_deg = {found:.3f}")
    minimal = tomllib.loads((d / "b_engine.toml").read_text())["engine"]
    assert minimal["bore_mm"] == pytest.approx(71.9) and minimal["compression_ratio"] == 10.5


def test_tdc_takes_a_fired_recording_by_the_fired_method(tmp_path, capsys):
    record(SimTestBed(speed_rpm=1200.0, load_nm=15.0, cycles=12, seed=2,
                      config=SimConfig().replace(adc={"sample_rate_hz": 25e3})), tmp_path / "fired.mcap",
           progress=False)
    assert main(["tdc", str(tmp_path / "fired.mcap"), "-o", str(tmp_path / "engine.toml")]) == 0
    out = capsys.readouterr().out
    assert "no usable motored cycle" in out and "estimating from the fired cycles" in out
    assert abs(tomllib.loads((tmp_path / "engine.toml").read_text())["engine"]["tdc_offset_deg"]) < 0.5


def test_tdc_exits_non_zero_when_the_methods_disagree(motored, capsys):
    d, _ = motored
    assert main(["tdc", str(d / "a.mcap"), "--tolerance", "0.0001", "-o", str(d / "never.toml")]) == 2
    err = capsys.readouterr().err
    assert "differ by" in err and "--tolerance" in err and not (d / "never.toml").exists()


@pytest.mark.parametrize("text, expect", [
    ("[engine]\nbore_mm = 79.0\n", "[engine]\ntdc_offset_deg = 0.512"),
    ("[engine]\ntdc_offset_deg=1   # old\n[encoder]\ntdc_offset_deg = 7\n", "[engine]\ntdc_offset_deg=0.512   # old\n"
     "[encoder]\ntdc_offset_deg = 7\n"),
    ("[encoder]\nppr = 360\n", "[encoder]\nppr = 360\n\n[engine]\ntdc_offset_deg = 0.512"),
])
def test_set_tdc_offset_edits_only_that_line(text, expect):
    out = set_tdc_offset(text, 0.5123)
    assert out.startswith(expect)
    assert tomllib.loads(out)["engine"]["tdc_offset_deg"] == 0.512


def _synthetic_record(phi_deg, o0_deg, step=0.1, n_cycles=5):
    """The simulator's exact motored trace (other engine, 1500 rpm) on every cylinder of a continuous
    record in the frame processed with offset ``o0`` of an engine whose index lies ``phi`` after TDC."""
    cfg = SimConfig().replace(**OTHER_ENGINE)
    geom = cfg.engine.geometry()
    table = cb.local_angle_table_deg(0.1)
    motored = cb.motored_trace_bar(geom, cfg.gas_exchange, cfg.motored, table, 1500.0, 1.0)[0]
    psi = step * np.arange(int(n_cycles * 720 / step))  # the record's frame: theta_true - phi + o0
    p = np.empty((psi.size, 3))
    for c, tdc in enumerate(geom.firing_tdc_deg):
        local = np.mod(psi + phi_deg - o0_deg - tdc + 360.0, 720.0) - 360.0
        p[:, c] = motored[np.rint((local + 360.0) / 0.1).astype(np.int64)]
    return cfg, geom, table, motored, p


def test_offsets_follow_the_processing_frame_and_bad_cycles_are_rejected():
    """A record processed with offset 0.3 deg of an engine whose index lies 1.0 deg after TDC: every
    cylinder's TDC appears 0.7 deg early; one hole, one fired cycle."""
    from crankpress.process.tdc import tdc_from_pressure

    phi_deg, o0_deg, step = 1.0, 0.3, 0.1
    cfg, geom, table, motored, p = _synthetic_record(phi_deg, o0_deg, step)
    fired = cb.pressure_traces_bar(geom, cfg.combustion, cfg.gas_exchange, table, 0.5, np.array([350.0]),
                                   np.array([-20.0]), np.array([55.0]))[0]
    fired_at = int(round((3 * 720 + 480 - (phi_deg - o0_deg)) / step))  # cylinder 3, cycle 3
    p[fired_at - 3600:fired_at + 3600, 2] = fired[:7200]
    hole = int(round((2 * 720 + 240) / step))  # cylinder 2, cycle 2
    p[hole - 50:hole + 50, 1] = np.nan
    p += np.random.default_rng(5).normal(0.0, 0.02, p.shape)
    res = tdc_from_pressure(geom, 0, step, p, processing_offset_deg=o0_deg)
    reasons = {(k, c): r for k, c, r in res.rejected}
    assert reasons[(2, 2)].startswith("incomplete trace") and reasons[(3, 3)].startswith("fired cycle")
    assert len(reasons) == 2 and res.thermodynamic.n == 12  # 4 + 5 + 5 TDCs with +-180 deg in the record
    for method in (res.thermodynamic, res.symmetry):
        assert abs(method.mean_deg - phi_deg) < 0.1
        assert all(abs(np.mean(v) - phi_deg) < 0.1 for v in method.per_cylinder.values())
    assert abs(res.symmetry_raw.mean_deg - phi_deg) > 0.4  # the raw axis is biased by the losses
    truth_loss = float(cb.cycle_metrics(geom, table, motored[None])["theta_pmax_deg"][0])
    assert abs(res.loss_angle.mean_deg - truth_loss) < 0.1


def test_a_large_offset_is_found_around_the_expected_one():
    from crankpress.process.tdc import tdc_from_pressure

    _, geom, _, _, p = _synthetic_record(23.7, 0.0, 0.2, n_cycles=3)
    p = p + np.random.default_rng(6).normal(0.0, 0.02, p.shape)
    lost = tdc_from_pressure(geom, 0, 0.2, p)  # sought around TDC in the index frame: too far
    assert lost.thermodynamic.n == 0 and all("not a motored compression" in r for _, _, r in lost.rejected)
    res = tdc_from_pressure(geom, 0, 0.2, p, expected_offset_deg=25.0)  # e.g. an engine file's rough value
    assert res.thermodynamic.n >= 6 and abs(res.offset_deg - 23.7) < 0.1 and abs(res.symmetry.mean_deg - 23.7) < 0.1


#: A four-cylinder engine (86 x 86 mm, firing order 1-3-4-2), the index or tooth 0 far from TDC.
FOUR_CYL_FAR = {"engine": {"bore_m": 0.086, "stroke_m": 0.086, "conrod_m": 0.145, "n_cylinders": 4,
                           "firing_tdc_deg": [0.0, 540.0, 180.0, 360.0]},
                "adc": {"channels": ["p_cyl1", "p_cyl2", "p_cyl3", "p_cyl4", "p_man"]}}
FOUR_CYL_FAR_ENGINE = ("[engine]\nbore_mm = 86.0\nstroke_mm = 86.0\nconrod_mm = 145.0\ncompression_ratio = 10.0\n"
                       "cylinders = 4\nfiring_order = [1, 3, 4, 2]\n")  # tdc_offset_deg not known


@pytest.mark.slow
@pytest.mark.parametrize("source, offset_deg", [("sim", -137.0), ("sim-teeth", 100.0)])
def test_tdc_finds_an_index_or_tooth_far_from_tdc_without_a_rough_value(tmp_path, capsys, source, offset_deg):
    """An index 137 deg before TDC, a tooth 0 100 deg after it, nothing stated: before the fix the
    cycle phase was sought 5..35 deg after the index (`cannot tell the firing TDC`), and on the
    wheel the pegging of the index frame gave a negative intake pressure (an internal error). The
    summary names what the offset places and the calibration the recording takes (on the wheel: tooth 0
    and --tooth-calibration, which `tdc` takes as `process` does; before, it spoke of the index edge and
    of --encoder, and refused --encoder naming a --tooth-calibration it had not)."""
    cfg = SimConfig().replace(encoder={"index_angle_deg": offset_deg if source == "sim" else 0.0}, **FOUR_CYL_FAR)
    (tmp_path / "bed.toml").write_text(cfg.to_toml())
    (tmp_path / "engine.toml").write_text(FOUR_CYL_FAR_ENGINE)
    wheel = ["--source", "sim-teeth", "--first-tooth-deg", str(offset_deg)] if source == "sim-teeth" else []
    assert main(["record", *wheel, "--config", str(tmp_path / "bed.toml"), "--motored", "--rpm", "1200",
                 "--cycles", "12", "--seed", "3", "--sample-rate", "25000", "-o", str(tmp_path / "m.mcap"),
                 "-q"]) == 0
    capsys.readouterr()
    assert main(["tdc", str(tmp_path / "m.mcap"), "--engine", str(tmp_path / "engine.toml"), "-o",
                 str(tmp_path / "found.toml"), "-q"]) == 0
    found = tomllib.loads((tmp_path / "found.toml").read_text())["engine"]["tdc_offset_deg"]
    assert abs(found - offset_deg) < 0.1, found
    said = " ".join(capsys.readouterr().out.split())
    where = "after" if offset_deg > 0 else "before"
    if source == "sim":
        assert "warning: no --encoder calibration: the marks are taken as exactly 1 deg apart" in said
        assert f"tdc_offset_deg = {found:+.3f}: the index edge lies {abs(found):.3f} deg {where} the firing" in said
        return
    assert "warning: no --tooth-calibration: the teeth are taken as exactly one pitch apart" in said
    assert "--encoder" not in said and "index edge" not in said, said
    assert f"tdc_offset_deg = {found:+.3f}: tooth 0 of the crank wheel lies {abs(found):.3f} deg {where} the " in said
    from crankpress.process.tooth_calibration import ToothCalibration

    ToothCalibration.nominal(60, 2).save(tmp_path / "teeth.json")  # the teeth where the simulator puts them
    assert main(["tdc", str(tmp_path / "m.mcap"), "--engine", str(tmp_path / "engine.toml"), "--tooth-calibration",
                 str(tmp_path / "teeth.json"), "-q"]) == 0
    said = " ".join(capsys.readouterr().out.split())
    assert "no --tooth-calibration" not in said and f"tdc_offset_deg = {found:+.3f}: tooth 0" in said, said


@pytest.mark.slow
def test_process_estimates_an_index_137_deg_before_tdc_from_fired_cycles(tmp_path, capsys):
    """Fired, the offset not stated: the phase is told from the pressure whatever the index's place,
    the offset estimated and the figures right (before the fix: `cannot tell the firing TDC`)."""
    cfg = SimConfig().replace(encoder={"index_angle_deg": -137.0}, **FOUR_CYL_FAR)
    record(SimTestBed(cfg, speed_rpm=1800.0, load_nm=30.0, cycles=12, seed=1), tmp_path / "f.mcap", progress=False)
    (tmp_path / "engine.toml").write_text(FOUR_CYL_FAR_ENGINE)
    assert main(["process", str(tmp_path / "f.mcap"), "--engine", str(tmp_path / "engine.toml"), "-o",
                 str(tmp_path / "f_p.mcap"), "-q"]) == 0
    said = " ".join(capsys.readouterr().out.split())  # the summary's lines wrapped to the terminal
    estimated = re.search(r"TDC offset estimated from \d+ fired cylinder-cycles: tdc_offset_deg = (\S+) deg", said)
    assert estimated is not None and abs(float(estimated.group(1)) + 137.0) < 0.3, said
    truth = {(t.cylinder, round(t.time_s, 3)): t for t in open_recording(tmp_path / "f.mcap").blocks("/truth/cycles")}
    got = [m for m in open_recording(tmp_path / "f_p.mcap").blocks("/derived/cycles") if not m.flags]
    pairs = [(m, truth[(m.cylinder, round(m.time_s, 3))]) for m in got]
    assert len(pairs) >= 36 and {m.cylinder for m, _ in pairs} == {1, 2, 3, 4}
    for m, t in pairs:
        assert m.firing_tdc_deg % 720.0 == t.firing_tdc_deg % 720.0
        assert m.pmax_bar == pytest.approx(t.pmax_bar, rel=3e-3) and abs(m.theta_pmax_deg - t.theta_pmax_deg) < 0.3
        assert m.imep_net_bar == pytest.approx(t.imep_net_bar, rel=0.01)
