"""Synthesised crank acceleration: closed form, small r/l form, truth correlation."""

from __future__ import annotations

import numpy as np
import pytest
from helpers.processing import processed

from crankpress.engine import EngineGeometry
from crankpress.process.synthesis import (
    DEFAULT_INERTIA_KG_M2,
    dx_dtheta_small_rl_m_per_rad,
    gas_torques_nm,
    inertia_from_metadata,
    synthesise_cycle,
    synthesised_acceleration_rad_s2,
)
from crankpress.recording.blocks import TruthKinematics

GEOM = EngineGeometry()


def test_gas_torque_matches_closed_form_exactly():
    """A synthetic trace: every term by hand, exact slider-crank and small r/l."""
    theta = np.arange(-120.0, 600.0, 1.0)
    p = np.column_stack([2.0 + 10.0 * np.cos(np.radians(theta - tdc)) ** 2
                         for tdc in GEOM.firing_tdc_deg])
    r, lam, area = GEOM.crank_radius_m, GEOM.lambda_ratio, 0.25 * np.pi * GEOM.bore_m**2
    total_exact, total_small = 0.0, 0.0
    for c, tdc in enumerate(GEOM.firing_tdc_deg):
        th = np.radians(theta - tdc)
        s, co = np.sin(th), np.cos(th)
        f = (p[:, c] - 1.0) * 1e5 * area
        total_exact = total_exact + f * r * s * (1 + lam * co / np.sqrt(1 - (lam * s) ** 2))
        total_small = total_small + f * r * s * (1 + lam * co)
    np.testing.assert_allclose(synthesised_acceleration_rad_s2(theta, p, GEOM, 0.2),
                               total_exact / 0.2, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(synthesised_acceleration_rad_s2(theta, p, GEOM, 0.2, exact=False),
                               total_small / 0.2, rtol=1e-12, atol=1e-9)
    # the two forms differ by O(lambda^3) only
    t_exact = gas_torques_nm(theta, p, GEOM)
    t_small = gas_torques_nm(theta, p, GEOM, exact=False)
    assert np.abs(t_exact - t_small).max() < 0.02 * np.abs(t_exact).max()


def test_small_rl_factor_and_errors():
    th = np.linspace(-360, 360, 721)
    np.testing.assert_allclose(dx_dtheta_small_rl_m_per_rad(GEOM, th),
                               GEOM.dx_dtheta_m_per_rad(th), atol=0.01 * GEOM.crank_radius_m)  # measured 0.4 %
    with pytest.raises(ValueError, match="shape"):
        gas_torques_nm(th, np.ones((721, 2)), GEOM)
    with pytest.raises(ValueError, match="inertia"):
        synthesised_acceleration_rad_s2(th, np.ones((721, 3)), GEOM, 0.0)


def test_inertia_from_metadata():
    _, meta, *_ = processed(0)
    assert inertia_from_metadata(meta) == pytest.approx(0.12)
    assert inertia_from_metadata({}) == DEFAULT_INERTIA_KG_M2


def test_correlates_with_truth_acceleration():
    """Measured pressure -> synthesised alpha vs the simulator's crank acceleration.

    They differ by the variable reciprocating inertia, friction and the coupling
    (measured at 1000 rpm 10 Nm: correlation 0.97); the mean cycle shapes agree.
    """
    blocks, meta, _, ecs, _, _ = processed(0)
    tk = [b for b in blocks if isinstance(b, TruthKinematics)]
    th0 = tk[0].theta0_deg
    alpha = np.concatenate([b.alpha_rad_s2 for b in tk])
    inertia = inertia_from_metadata(meta)
    syn, true = [], []
    for ec in ecs:
        s = synthesise_cycle(ec, GEOM, inertia)
        np.testing.assert_array_equal(s.theta_deg, ec.theta_deg)
        syn.append(s.alpha_rad_s2)
        true.append(alpha[np.round(ec.theta_deg - th0).astype(int)])
    syn, true = np.concatenate(syn), np.concatenate(true)
    assert np.corrcoef(syn, true)[0, 1] > 0.95
    assert 0.5 < syn.std() / true.std() < 1.5
