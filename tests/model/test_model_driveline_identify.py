"""Identifying the driveline from the torque balance of the training cycles (model/driveline.py).

A synthetic two-inertia crank train (integrated here by RK4 in the crank angle, a known gas
torque) is identified to a few per cent; the grey-box fit on simulator recordings against the
simulator's true coupling; train's lagged-inverse prior on the identified driveline streams
bit for bit and round-trips its document.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from crankpress.conventions import CYCLE_START_DEG, PA_PER_BAR
from crankpress.model.baselines import KinematicHistory, LaggedInverse
from crankpress.model.driveline import MODE_NEAR_FACTOR, DrivelineFit, firing_hz, identify_driveline
from crankpress.model.estimator import EstimatorKind
from crankpress.model.workflow import DRIVELINE_KEY, TrainSettings, driveline_text, input_arrays, train_recordings
from crankpress.process.dataset import CycleSet
from crankpress.process.order_filter import order_filter_offline
from crankpress.recording.info import RecordingInfo

ENGINE = RecordingInfo.from_metadata({}).engine  # the built-in three-cylinder
STEP_DEG = 2.0
#: The synthetic crank train: crank and flywheel, reciprocating mass per cylinder, the dynamometer
#: behind a spring-damper of 17 Hz (crank held), damping ratio 0.04; friction c0 + c1 omega.
J0, M_REC, J_D, F_D_HZ, ZETA_D, C0_NM, C1_NM_S = 0.10, 0.35, 0.35, 17.0, 0.04, 4.0, 0.01


def _pressure_bar(local_deg: np.ndarray, peak_bar: float) -> np.ndarray:
    loc = (local_deg + 360.0) % 720.0 - 360.0
    return 1.0 + 4.0 * np.exp(-(loc / 70.0) ** 2) + peak_bar * np.exp(-((loc - 12.0) / 28.0) ** 2)


def _two_inertia(points: tuple[tuple[float, float], ...], n_cycles: int, settle_cycles: int) -> list[CycleSet]:
    """Records of the two-inertia crank train at ``points`` ((rpm, peak bar), ...), RK4 in the crank angle.

    State per record: time, engine speed, twist (dyno minus engine angle), dyno speed; the
    dynamometer holds a constant brake torque (the cycle-mean engine torque at the set speed).
    """
    geo = ENGINE.corrected_geometry()
    tdc = np.asarray(geo.firing_tdc_deg)
    area = PA_PER_BAR * geo.piston_area_m2
    k = (2.0 * math.pi * F_D_HZ) ** 2 * J_D
    c = 2.0 * ZETA_D * math.sqrt(k * J_D)
    omega_set = np.array([rpm * math.pi / 30.0 for rpm, _ in points])
    peak = np.array([p for _, p in points])

    n_s = int(720 / STEP_DEG)
    total = (settle_cycles + n_cycles) * n_s
    half = CYCLE_START_DEG + STEP_DEG / 2 * np.arange(2 * total + 1)  # every angle RK4 evaluates at
    local = half[:, None] - tdc[None, :]
    x1, x2 = geo.dx_dtheta_m_per_rad(local), geo.d2x_dtheta2_m_per_rad2(local)
    p_half = _pressure_bar(local[None], peak[:, None, None])
    t_gas = ((p_half - ENGINE.crankcase_pressure_bar) * x1[None]).sum(axis=2) * area  # (record, angle)
    j_half = J0 + M_REC * (x1 * x1).sum(axis=1)
    jp_half = M_REC * (x1 * x2).sum(axis=1)  # half dJ/dtheta

    def balance(i: int, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:  # i: index into ``half``
        t_c = k * y[:, 2] + c * (y[:, 3] - y[:, 1])
        alpha = (t_gas[:, i] - C0_NM - C1_NM_S * y[:, 1] + t_c - jp_half[i] * y[:, 1] ** 2) / j_half[i]
        return alpha, t_c

    t_brake = t_gas[:, :2 * n_s].mean(axis=1) - C0_NM - C1_NM_S * omega_set

    def rhs(i: int, y: np.ndarray) -> np.ndarray:
        alpha, t_c = balance(i, y)
        alpha_d = (-t_c - t_brake) / J_D
        return np.stack([1.0 / y[:, 1], alpha / y[:, 1], (y[:, 3] - y[:, 1]) / y[:, 1], alpha_d / y[:, 1]], axis=1)

    y = np.stack([np.zeros_like(omega_set), omega_set, -t_brake / k, omega_set], axis=1)
    h = math.radians(STEP_DEG)
    om, al = np.empty((len(points), total)), np.empty((len(points), total))
    theta = half[:-1:2]
    for i in range(total):
        om[:, i], al[:, i] = y[:, 1], balance(2 * i, y)[0]
        k1 = rhs(2 * i, y)
        k2 = rhs(2 * i + 1, y + h / 2 * k1)
        k3 = rhs(2 * i + 1, y + h / 2 * k2)
        k4 = rhs(2 * i + 2, y + h * k3)
        y = y + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    sets = []
    per_rev = int(360 / STEP_DEG)
    keep = slice(settle_cycles * n_s, total)
    th = theta[keep].reshape(n_cycles, n_s) - 720.0 * settle_cycles  # the record's first cycle at CYCLE_START_DEG
    for r in range(len(points)):
        # the pipeline's zero-phase order filter on speed and acceleration
        w = order_filter_offline(om[r], per_rev)[keep].reshape(n_cycles, n_s)
        a = order_filter_offline(al[r], per_rev)[keep].reshape(n_cycles, n_s)
        p = _pressure_bar(th[..., None] - tdc, peak[r])
        sets.append(CycleSet(cycles=np.arange(n_cycles), theta_deg=th, omega_rad_s=w, alpha_rad_s2=a,
                             merged_bar=p.max(axis=-1), pressure_bar=p, metrics={}, engine=ENGINE,
                             cylinders=(1, 2, 3)))
    return sets


def _true_inertias() -> tuple[float, float]:
    """(J_e, J_d / J_e) of the synthetic crank train."""
    geo = ENGINE.corrected_geometry()
    ring = np.arange(0.0, 360.0, STEP_DEG)[:, None] - np.asarray(geo.firing_tdc_deg)[None, :]
    je = J0 + M_REC * float((geo.dx_dtheta_m_per_rad(ring) ** 2).sum(axis=1).mean())
    return je, J_D / je


@pytest.fixture(scope="module")
def synthetic():
    return _two_inertia(((1000.0, 8.0), (2000.0, 12.0)), n_cycles=10, settle_cycles=16)


def test_the_modes_of_a_two_inertia_crank_train_are_recovered(synthetic):
    fit = identify_driveline(synthetic, [np.arange(len(cs)) for cs in synthetic])
    je, ratio = _true_inertias()
    assert fit.hz == pytest.approx(F_D_HZ, rel=0.02)
    # the damping, c w / 2 k, less well: the filter holds the acceleration over each step
    # (baselines.driveline_filter), half a step's lag that reads as less damping (-19 % at 2 deg)
    assert 0.7 * ZETA_D <= fit.zeta <= ZETA_D
    assert fit.inertia_ratio == pytest.approx(ratio, rel=0.03)
    assert fit.engine_inertia_kg_m2 == pytest.approx(je, rel=0.02)
    assert fit.mass_kg == pytest.approx(M_REC, rel=0.05)
    assert fit.two_inertia_hz == pytest.approx(F_D_HZ * math.sqrt(1.0 + ratio), rel=0.02)
    assert fit.residual_ratio < 0.05  # the coupling explains nearly all of what the crank alone leaves
    # the coupled mode (~36 Hz) lies between the firing frequencies of 1000 and 2000 rpm (25, 50 Hz)
    fire = [firing_hz(cs) for cs in synthetic]
    assert fire == pytest.approx([25.0, 50.0], rel=0.03)
    assert fit.matters((min(fire), max(fire)))
    assert not fit.matters((fit.two_inertia_hz * MODE_NEAR_FACTOR * 1.01, 3 * fit.two_inertia_hz))


def test_a_driveline_that_explains_nothing_is_not_used():
    base = dict(hz=17.0, zeta=0.04, inertia_ratio=3.0, j0_kg_m2=0.08, mass_kg=0.3, engine_inertia_kg_m2=0.1)
    assert DrivelineFit(**base, rms_nm=1.0, rms_without_nm=10.0).matters((25.0, 50.0))
    assert not DrivelineFit(**base, rms_nm=8.0, rms_without_nm=10.0).matters((25.0, 50.0))
    assert not DrivelineFit(**{**base, "inertia_ratio": -3.0}, rms_nm=1.0, rms_without_nm=10.0).matters((25.0, 50.0))
    assert not DrivelineFit(**base, rms_nm=1.0, rms_without_nm=10.0).matters((50.0, 100.0))  # 34 Hz: below 50 / sqrt 2


def test_identification_needs_every_cylinder(synthetic):
    cs = synthetic[0]
    one = CycleSet(cycles=cs.cycles, theta_deg=cs.theta_deg, omega_rad_s=cs.omega_rad_s, alpha_rad_s2=cs.alpha_rad_s2,
                   merged_bar=cs.merged_bar, pressure_bar=cs.pressure_bar[..., :1], metrics={}, engine=ENGINE,
                   cylinders=(1,))
    with pytest.raises(ValueError, match="every cylinder 1..3"):
        identify_driveline([one], [np.arange(len(one))])


@pytest.mark.slow
def test_train_puts_the_identified_driveline_into_its_prior(synthetic):
    t = train_recordings(synthetic, TrainSettings(hidden=3, epochs=1, train_cycles=5, val_cycles=3, gap=0,
                                                  block_cycles=2, baselines=False))
    record = t.trained.provenance[DRIVELINE_KEY]
    assert record["used"] is True
    assert driveline_text(record).endswith("the prior regresses on the acceleration decoupled from it")
    assert "not used" in driveline_text({**record, "used": False})
    prior = t.trained.estimators[EstimatorKind.RAGD].prior
    assert isinstance(prior, LaggedInverse)
    assert prior.driveline_hz == record["hz"] == pytest.approx(F_D_HZ, rel=0.05)
    assert prior.driveline_inertia_ratio == record["inertia_ratio"]
    # the document holds the identified values: loaded back, the same predictions
    again = LaggedInverse.from_dict(prior.to_dict())
    u = input_arrays(synthetic[1], ("alpha", "omega"))
    whole = prior.predict(u)
    assert np.array_equal(again.predict(u), whole)
    # streamed over uneven cuts, bit for bit the whole record's
    flat = u.reshape(-1, u.shape[-1])
    state, out = KinematicHistory(), []
    for lo, hi in ((0, 7), (7, 400), (400, 401), (401, flat.shape[0])):
        state, p = prior.predict_stream(state, flat[lo:hi])
        out.append(p)
    assert np.array_equal(np.concatenate(out), whole.reshape(-1))
    # switched off: the prior as before
    off = train_recordings(synthetic, TrainSettings(hidden=3, epochs=1, train_cycles=5, val_cycles=3, gap=0,
                                                    block_cycles=2, baselines=False, driveline="none"))
    assert off.trained.estimators[EstimatorKind.RAGD].prior.driveline_hz == 0.0
    assert DRIVELINE_KEY not in off.trained.provenance


def _without_driveline_keys(doc):
    """A document as written before the driveline options (the keys dropped at every depth)."""
    if isinstance(doc, dict):
        return {k: _without_driveline_keys(v) for k, v in doc.items() if not k.startswith("driveline_")}
    return [_without_driveline_keys(v) for v in doc] if isinstance(doc, list) else doc


@pytest.mark.slow
def test_a_bundle_written_before_loads_and_predicts_as_before(synthetic, tmp_path):
    import json

    from crankpress.model.io import bundle_paths
    from crankpress.model.workflow import load_bundle, predictions, save_bundle

    t = train_recordings(synthetic, TrainSettings(hidden=3, epochs=1, train_cycles=5, val_cycles=3, gap=0,
                                                  block_cycles=2, driveline="none"))
    main = save_bundle(tmp_path / "b", t.trained)
    before = predictions(load_bundle(main), synthetic[0])
    stripped = 0
    for path in bundle_paths(tmp_path / "b"):
        if path.suffix == ".json" and path.exists():
            text = path.read_text()
            stripped += text.count('"driveline_')
            path.write_text(json.dumps(_without_driveline_keys(json.loads(text))))
    assert stripped >= 6  # the prior's three keys and the lagged-inverse row's
    after = predictions(load_bundle(main), synthetic[0])
    assert before.keys() == after.keys()
    for key in before:
        assert np.array_equal(before[key], after[key]), key


def _without_cycle(cs, k: int):
    """``cs`` with its ``k``-th cycle left out, as a flagged cycle is."""
    cut = {name: np.delete(getattr(cs, name), k, axis=0)
           for name in ("cycles", "omega_rad_s", "alpha_rad_s2", "merged_bar", "pressure_bar")}
    return dataclasses.replace(cs, **cut, metrics={key: np.delete(v, k, axis=0) for key, v in cs.metrics.items()},
                               time_s=None if cs.time_s is None else np.delete(cs.time_s, k))


#: The simulator's default engine with its coupling mode moved between the firing frequencies of
#: 1000 and 2000 rpm (three cylinders: 25-50 Hz).
SIM = {"coupling": {"mode_hz": 35.0, "damping_ratio": 0.06}, "adc": {"sample_rate_hz": 20e3}}


@pytest.mark.slow
def test_the_grey_box_fit_finds_the_simulators_coupling(tmp_path):
    from helpers.processing import calibration

    from crankpress.acquire.capture import record
    from crankpress.acquire.sim.config import SimConfig
    from crankpress.acquire.sim.testbed import SimTestBed
    from crankpress.process.dataset import load_cycles
    from crankpress.process.offline import process_recording

    cfg = SimConfig().replace(**SIM)
    sets = []
    for i, (rpm, nm) in enumerate(((1000, 10), (2000, 20))):
        raw, out = tmp_path / f"{rpm}.mcap", tmp_path / f"{rpm}_p.mcap"
        record(SimTestBed(cfg, speed_rpm=rpm, load_nm=nm, cycles=24, seed=70 + i), raw, progress=False)
        # the encoder calibrated (its mark errors, left in, swamp the torque balance: the rule then says no)
        process_recording(raw, out, calibration=calibration(), progress=False)
        sets.append(load_cycles(out))
    sets[1] = _without_cycle(sets[1], len(sets[1]) // 2)  # a dropped cycle: the filters restart after it
    fit = identify_driveline(sets, [np.arange(len(cs)) for cs in sets])
    k, jd, je = cfg.coupling_stiffness_nm_per_rad(), cfg.dyno.j_kg_m2, cfg.mean_engine_inertia_kg_m2()
    f_true, zeta_true = math.sqrt(k / jd) / (2 * math.pi), cfg.coupling_damping_nm_s_per_rad() / (2 * math.sqrt(k * jd))
    # the coupled mode to 3 %, the engine's inertia to 8 %; the split between the dynamometer's mode
    # and its inertia, and the damping (the dynamometer's speed loop adds some), less well
    assert fit.two_inertia_hz == pytest.approx(cfg.coupling.mode_hz, rel=0.03)
    assert fit.engine_inertia_kg_m2 == pytest.approx(je, rel=0.08)
    assert fit.hz == pytest.approx(f_true, rel=0.15)
    assert fit.inertia_ratio == pytest.approx(jd / je, rel=0.3)
    assert zeta_true <= fit.zeta <= 2.0 * zeta_true
    fire = [firing_hz(cs) for cs in sets]
    assert fit.matters((min(fire), max(fire)))
