"""The angle conventions: cylinder-local angles and cycle numbers."""

import numpy as np

from crankpress.conventions import (
    FIRING_TDC_DEG,
    cycle_of,
    firing_tdc_deg,
    rad_s_to_rpm,
    rpm_to_rad_s,
    wrap_local_deg,
)


def test_local_angle_and_cycle_of_each_cylinder():
    for c, tdc in enumerate(FIRING_TDC_DEG, start=1):
        for k in (0, 1, 7):
            fire = firing_tdc_deg(k, c)
            assert fire == 720 * k + tdc
            assert wrap_local_deg(fire - tdc) == 0.0 and wrap_local_deg(fire - 180.0 - tdc) == -180.0
            assert cycle_of(fire - 360.0, c) == k and cycle_of(fire + 359.9, c) == k
            assert cycle_of(fire + 360.0, c) == k + 1
    assert np.array_equal(wrap_local_deg([-360.0, 0.0, 359.5, 360.0]), [-360.0, 0.0, 359.5, -360.0])


def test_speed_units():
    assert abs(rpm_to_rad_s(1000.0) - 104.71975511965977) < 1e-12
    assert abs(rad_s_to_rpm(rpm_to_rad_s(1500.0)) - 1500.0) < 1e-9
