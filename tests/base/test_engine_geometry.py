"""Slider-crank geometry of crankpress.engine against closed forms."""

import math

import numpy as np

from crankpress.engine import EngineGeometry


def test_swept_volume_default_engine():
    g = EngineGeometry()
    assert abs(g.displacement_m3 - 1.125e-3) < 2e-6
    assert math.isclose(g.swept_volume_m3, math.pi / 4 * 0.079**2 * 0.0765)


def test_volume_at_tdc_and_bdc():
    g = EngineGeometry()
    vc = g.swept_volume_m3 / (g.compression_ratio - 1.0)
    assert math.isclose(float(g.cylinder_volume_m3(0.0)), vc, rel_tol=1e-12)
    assert math.isclose(float(g.cylinder_volume_m3(180.0)), vc + g.swept_volume_m3,
                        rel_tol=1e-12)
    assert math.isclose(float(g.cylinder_volume_m3(-360.0)), vc, rel_tol=1e-12)
    # compression ratio
    assert math.isclose(float(g.cylinder_volume_m3(180.0) / g.cylinder_volume_m3(0.0)), 10.0)
    # at 90 deg: x = r + l - sqrt(l^2 - r^2)
    r, l = g.crank_radius_m, g.conrod_m
    assert math.isclose(float(g.piston_position_m(90.0)), r + l - math.sqrt(l * l - r * r))


def test_derivatives_match_finite_differences():
    g = EngineGeometry()
    th = np.linspace(-360.0, 360.0, 1441)
    d = 1e-4
    fd = (g.cylinder_volume_m3(th + d) - g.cylinder_volume_m3(th - d)) / (2 * math.radians(d))
    np.testing.assert_allclose(g.dvolume_dtheta_m3_per_rad(th), fd, rtol=0, atol=1e-12)
    fd2 = (g.dx_dtheta_m_per_rad(th + d) - g.dx_dtheta_m_per_rad(th - d)) / (2 * math.radians(d))
    np.testing.assert_allclose(g.d2x_dtheta2_m_per_rad2(th), fd2, rtol=0, atol=1e-8)


def test_gas_torque_and_symmetry():
    g = EngineGeometry()
    assert float(g.gas_torque_nm(10.0, 0.0)) == 0.0
    # positive pressure on the expansion stroke drives the crank
    assert float(g.gas_torque_nm(10.0, 30.0)) > 0.0
    assert float(g.gas_torque_nm(10.0, -30.0)) < 0.0
    # paper's small-r/l approximation agrees to O(lambda^3)
    th = np.radians(40.0)
    approx = 10e5 * g.piston_area_m2 * g.crank_radius_m * math.sin(th) * (
        1 + g.lambda_ratio * math.cos(th))
    assert math.isclose(float(g.gas_torque_nm(10.0, 40.0)), approx, rel_tol=5e-3)
    x = g.piston_position_m(np.array([50.0, -50.0, 310.0]))
    np.testing.assert_allclose(x, x[0])
