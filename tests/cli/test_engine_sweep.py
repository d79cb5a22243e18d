"""Engines the defaults do not cover, end to end as a test-bed engineer runs them (record, process,
info): a motored run is not rated for misfires (nothing fires) and its summaries say that no
cylinder-cycle burnt, as it should, instead of counting every one a misfire."""

from __future__ import annotations

import pytest

from crankpress.acquire.sim.config import SimConfig
from crankpress.cli import main
from crankpress.process.offline import MOTORED_NOT_RATED, format_figures
from crankpress.recording import blocks as B
from crankpress.recording.reader import open_recording

FOUR = SimConfig().replace(engine={"n_cylinders": 4, "firing_tdc_deg": (0.0, 540.0, 180.0, 360.0)},
                           adc={"channels": ("p_cyl1", "p_cyl2", "p_cyl3", "p_cyl4", "p_man")})


@pytest.mark.slow
def test_motored_four_cylinder_rates_no_misfire(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "bed4.toml").write_text(FOUR.to_toml(), encoding="utf-8")
    assert main(["record", "--config", "bed4.toml", "--motored", "--rpm", "1000", "--cycles", "30", "-q",
                 "-o", "m.mcap"]) == 0
    truth = list(open_recording(tmp_path / "m.mcap").blocks("/truth/cycles"))
    assert len(truth) > 100 and all(t.heat_j == 0.0 for t in truth)  # the simulator burnt nothing
    capsys.readouterr()
    assert main(["process", "m.mcap", "-q", "-o", "p.mcap"]) == 0
    out = " ".join(capsys.readouterr().out.split())
    rec = open_recording(tmp_path / "p.mcap")
    cycles = list(rec.blocks("/derived/cycles"))
    assert len(cycles) >= 110
    assert "/derived/misfire" not in {t.topic for t in rec.topics()}  # before: 9 of 107 firings rated misfires
    assert f"misfires from the crank kinematics: {MOTORED_NOT_RATED}" in out
    assert " misfires in " not in out and "misfire " not in out.replace("misfires from", "")
    assert f"combustion: none in {len(cycles)} cylinder-cycles, as the recording is motored" in out
    assert main(["info", "p.mcap"]) == 0
    out = " ".join(capsys.readouterr().out.split())
    assert f"misfires from the crank kinematics: {MOTORED_NOT_RATED}" in out
    assert f"combustion: none in {len(cycles)} cylinder-cycles, as the recording is motored" in out
    assert " misfires in " not in out


def test_motored_summary_warns_of_cycles_that_burnt():
    normal, misfire = int(B.CombustionClass.NORMAL), int(B.CombustionClass.MISFIRE)
    lines = " ".join(" ".join(format_figures([20.0] * 4, [-0.3] * 4, [0] * 4,
                                             combustion=[misfire, normal, misfire, normal], motored=True)).split())
    assert ("warning: 2 of 4 cylinder-cycles of this motored recording burnt (from the heat release): is it "
            "motored (test_point.mode)?") in lines
    fired = format_figures([20.0] * 4, [5.0] * 4, [0] * 4, combustion=[misfire, normal, normal, normal])
    assert "  combustion: 1 misfire in 4 cylinder-cycles (from the heat release)" in fired


@pytest.mark.slow
def test_a_model_of_one_speed_reads_it_once(tmp_path):
    """A model trained on one recording of a motored 4-cylinder (its speed held to 0.1 rpm): `train`
    printed 'trained at 1000-1000 rpm', and `evaluate` at 700 rpm 'the trained speed range 1000-1000 rpm'."""
    from crankpress.acquire.capture import record
    from crankpress.acquire.sim.testbed import SimTestBed
    from crankpress.cli.model import validity_text
    from crankpress.model.multi import outside_range
    from crankpress.process.dataset import load_cycles
    from crankpress.process.offline import process_recording

    assert validity_text({"speed_rpm": [999.8, 1000.3], "load_nm": [-18.158, -18.158]}) == (
        "trained at 1000 rpm, -18.158 Nm")
    assert validity_text({"speed_rpm": [1000.0, 1600.0], "load_nm": [10.0, 20.0]}) == (
        "trained at 1000-1600 rpm, 10-20 Nm")
    record(SimTestBed(FOUR, speed_rpm=700.0, cycles=12, seed=2, mode="motored"), tmp_path / "m.mcap", progress=False)
    process_recording(tmp_path / "m.mcap", tmp_path / "p.mcap", progress=False)
    cs = load_cycles(tmp_path / "p.mcap")
    flags, reasons = outside_range({"speed_rpm": [999.8, 1000.3]}, cs)
    assert flags.all() and len(reasons) == 1
    assert reasons[0] == f"{len(cs)} of {len(cs)} cycles (mean speed 700 rpm) lie outside the trained speed 1000 rpm"
    from crankpress.model.multi import SPEED_MARGIN, cycle_speed_rpm

    r = sorted(cycle_speed_rpm(cs).tolist())
    assert r[0] < r[1]
    flags, reasons = outside_range({"speed_rpm": [(r[0] + r[1]) / 2 / (1 - SPEED_MARGIN), 1000.0]}, cs)
    assert flags.sum() == 1 and f"1 of {len(cs)} cycles (mean speed 700 rpm) lies outside" in reasons[0]  # singular


@pytest.mark.parametrize("tdc, comment", [
    ((0.0, 540.0, 180.0, 360.0), "# or firing_order = [1, 3, 4, 2]: position i fires at 720 i / n"),
    ((0.0, 144.0, 576.0, 288.0, 432.0), "# or firing_order = [1, 2, 4, 5, 3]: position i fires at 720 i / n"),
    ((0.0, 180.0), "# fires unevenly: only the angles say it"),
])
def test_a_written_description_names_its_own_firing_order(tmp_path, tdc, comment):
    """`crankpress tdc` of a 4-cylinder wrote 'firing_tdc_deg = [0.0, 540.0, 180.0, 360.0]   # or firing_order =
    [1, 2, 3]', the template's three-cylinder order beside a four-cylinder's angles."""
    from crankpress.engine_description import load_engine

    path = tmp_path / "e.toml"
    path.write_text(f"[engine]\ncylinders = {len(tdc)}\nfiring_tdc_deg = {list(tdc)}\n", encoding="utf-8")
    text = load_engine(path).to_toml()
    line = next(ln for ln in text.splitlines() if ln.startswith("firing_tdc_deg"))
    assert comment in line
    if "firing_order = [" in comment:  # the order given instead of the angles says the same
        order = comment.split("firing_order = ")[1].split(":")[0]
        path.write_text(f"[engine]\ncylinders = {len(tdc)}\nfiring_order = {order}\n", encoding="utf-8")
        assert load_engine(path).geometry.firing_tdc_deg == pytest.approx(tdc)


def test_a_motored_plot_title_gives_its_torque_to_four_digits():
    """A motored single cylinder's brake torque (the dynamometer drives it) is stored as -5.91803 N m;
    the plot titles read '1000 rpm, -5.91803 Nm, motored'."""
    from crankpress.cli.plot import operating_point

    tp = {"speed_rpm": 1000.0, "load_nm": -5.91803, "mode": "motored"}
    assert operating_point({"test_point": tp}) == "1000 rpm, -5.918 Nm, motored"
    assert operating_point({"test_point": {"speed_rpm": 1500.0, "load_nm": 12.5}}) == "1500 rpm, 12.5 Nm"
