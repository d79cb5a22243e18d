"""crankpress.process: encoder calibration, crank kinematics, pressure on crank angle, pegging,
cycle metrics - streaming numba stages, the same live and offline (see docs/processing.md)."""
