"""NI-DAQmx source: everything that does not need NI hardware."""

import sys
from unittest import mock

import numpy as np
import pytest
from helpers.daq import TOML

from crankpress.acquire import nidaqmx_source as nd
from crankpress.acquire.sources import SourceError
from crankpress.recording.blocks import CounterKind


@pytest.fixture
def cfg(tmp_path):
    p = tmp_path / "daq.toml"
    p.write_text(TOML)
    return nd.DaqmxConfig.from_toml(p)


def test_plan_arms_every_task_on_the_tdc_trigger(cfg):
    steps = nd.plan_tasks(cfg)
    assert {s.task for s in steps} == {"ci_rev", "ci_deg", "ai"}
    period = [s for s in steps if s.path.endswith("add_ci_period_chan")]
    assert [s.kwargs["counter"] for s in period] == ["Dev1/ctr0", "Dev1/ctr1"]
    assert all(s.kwargs["units"] == "TimeUnits.TICKS" for s in period)
    arm = [s for s in steps if s.path == "triggers.arm_start_trigger.dig_edge_src"]
    assert [s.value for s in arm] == ["/Dev1/PFI8", "/Dev1/PFI8"]
    ai_trig = [s for s in steps if s.path.endswith("cfg_dig_edge_start_trig")]
    assert ai_trig[0].kwargs == {"trigger_source": "/Dev1/PFI8", "trigger_edge": "Edge.RISING"}
    clk = [s for s in steps if s.path.endswith("cfg_samp_clk_timing")][0]
    assert clk.kwargs["rate"] == 100e3 and clk.kwargs["samps_per_chan"] == 1_000_000
    timebase = [s.value for s in steps if s.path.endswith("ci_ctr_timebase_src")]
    assert timebase == ["80MHzTimebase", "80MHzTimebase"]


def test_plan_applies_to_a_daqmx_like_api(cfg):
    module = mock.MagicMock()
    tasks = {name: mock.MagicMock() for name in ("ci_rev", "ci_deg", "ai")}
    nd.apply_plan(module, tasks, nd.plan_tasks(cfg))
    tasks["ci_rev"].ci_channels.add_ci_period_chan.assert_called_once()
    kw = tasks["ci_rev"].ci_channels.add_ci_period_chan.call_args.kwargs
    assert kw["units"] is module.constants.TimeUnits.TICKS and kw["counter"] == "Dev1/ctr0"
    assert tasks["ci_deg"].ci_channels[0].ci_period_term == "/Dev1/PFI9"
    assert tasks["ai"].ai_channels.add_ai_voltage_chan.call_count == 2
    trig = tasks["ai"].triggers.start_trigger.cfg_dig_edge_start_trig.call_args.kwargs
    assert trig["trigger_edge"] is module.constants.Edge.RISING


def test_reads_become_blocks(cfg):
    b = nd.counter_block_from_read("deg", np.array([222_222, 222_230], dtype=np.uint32), 360, 0.25)
    assert b.kind == CounterKind.PERIOD and b.first_edge == 360 and b.timebase_hz == 80e6
    with pytest.raises(SourceError, match="uint32 ticks, got float64"):
        nd.counter_block_from_read("deg", np.ones(2), 0, 0.0)
    chans = nd.analog_channels(cfg.analog)
    raw = np.array([[1, 2, 3], [-4, -5, -6]], dtype=np.int16)
    a = nd.analog_block_from_read(chans, raw, 100e3, 200)
    assert a.codes.shape == (3, 2) and a.codes[:, 1].tolist() == [-4, -5, -6]
    assert a.time_s == 0.002 and a.channels[0].volts_per_code == 20.0 / 65536
    np.testing.assert_allclose(a.values("p_cyl1"), np.array([1, 2, 3]) * 20 / 65536 * 15.0)
    with pytest.raises(SourceError, match=r"int16 of shape \(2, n\)"):
        nd.analog_block_from_read(chans, raw.T, 100e3, 0)


def test_invalid_config_is_refused(cfg):
    bad = nd.DaqmxConfig(cfg.counters + cfg.counters[:1], cfg.analog)
    with pytest.raises(SourceError, match="once each"):
        nd.plan_tasks(bad)


def test_missing_package_gives_one_clear_error(cfg, monkeypatch):
    monkeypatch.setitem(sys.modules, "nidaqmx", None)
    with pytest.raises(SourceError, match=r"pip install 'crankpress\[nidaqmx\]'"):
        nd.NidaqmxSource(cfg)


def test_missing_driver_gives_one_clear_error(cfg, monkeypatch):
    fake = mock.MagicMock()
    system = mock.MagicMock()
    type(system.System.local.return_value).driver_version = mock.PropertyMock(
        side_effect=OSError("libnidaqmx.so not found"))
    monkeypatch.setitem(sys.modules, "nidaqmx", fake)
    monkeypatch.setitem(sys.modules, "nidaqmx.system", system)
    with pytest.raises(SourceError, match="NI-DAQmx driver is not available.*libnidaqmx"):
        nd.NidaqmxSource(cfg)
