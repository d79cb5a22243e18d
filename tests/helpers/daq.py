"""An NI-DAQmx task description (no hardware needed)."""

from __future__ import annotations

TOML = """
[trigger]
terminal = "/Dev1/PFI8"
edge = "rising"

[[counter]]
role = "rev"
counter = "Dev1/ctr0"
input_terminal = "/Dev1/PFI8"

[[counter]]
role = "deg"
counter = "Dev1/ctr1"
input_terminal = "/Dev1/PFI9"

[analog]
sample_rate_hz = 100000.0
range_v = 10.0

[[analog.channel]]
role = "p_cyl1"
physical = "Dev1/ai0"
unit = "bar"
unit_per_volt = 15.0
sensor = "piezo"

[[analog.channel]]
role = "p_man"
physical = "Dev1/ai1"
unit = "bar"
unit_per_volt = 0.25
"""
