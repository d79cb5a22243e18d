"""`crankpress plot` of the processed files that lack half of the chain: a CAN tooth log processed (crank
kinematics, no cylinder pressure) draws its crank speed, the values of its /derived/kinematics in rpm and
the simulator's set speed on average; an angle-domain import processed (pressure, no crank kinematics)
draws its pressure figures, the pressures of the imported CSV, and refuses only the speed, naming the
figures it gives. Both had been refused: the first as "a raw unknown recording ... process it" (it was
processed), the second with the model's reason for needing kinematics."""

from __future__ import annotations

import argparse

import numpy as np
import pytest
from helpers.own_data_files import angle_csv, doc_files

from crankpress.cli import main
from crankpress.cli.plot import WHATS, plot_figure
from crankpress.conventions import rad_s_to_rpm
from crankpress.process.dataset import kinematics_on_grid
from crankpress.recording import blocks as B
from crankpress.recording.reader import open_recording


def args(**kw) -> argparse.Namespace:
    return argparse.Namespace(**{"what": None, "cycle": None, "count": 1, "cylinder": None, **kw})


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("plot_half")
    assert main(["record", "--source", "sim-teeth", "--can", "--crank-wheel", "36-2-1", "--rpm", "2700",
                 "--cycles", "10", "--seed", "5", "-o", str(d / "can.mcap"), "-q"]) == 0
    assert main(["process", str(d / "can.mcap"), "-o", str(d / "can_p.mcap"), "-q"]) == 0
    angle_csv(d / "angle.csv")
    (d / "angle.toml").write_text(doc_files()["angle.toml"])
    assert main(["import", str(d / "angle.csv"), "--map", str(d / "angle.toml"), "-o", str(d / "angle.mcap"),
                 "-q"]) == 0
    assert main(["process", str(d / "angle.mcap"), "-o", str(d / "angle_p.mcap"), "-q"]) == 0
    return d


def test_a_file_processed_without_pressure_draws_its_crank_speed(files, tmp_path, capsys):
    path = files / "can_p.mcap"
    assert main(["plot", str(path), "-o", str(tmp_path / "s.png")]) == 0
    assert "the speed figure" in capsys.readouterr().out and (tmp_path / "s.png").stat().st_size > 0
    what, fig = plot_figure(path, args(count=3))
    assert what == "speed" and WHATS["kinematics"] == ("speed",)
    kin = [b for b in open_recording(path).blocks("/derived/kinematics") if isinstance(b, B.Kinematics)]
    step = max(b.step_deg for b in kin)
    lo, w, _ = kinematics_on_grid(kin, step)
    lines = fig.axes[0].get_lines()
    assert len(lines) == 3
    for line in lines:
        k = int(line.get_label().split()[1])
        x, rpm = line.get_xdata(), line.get_ydata()
        assert x[0] == 0.0 and x[-1] == 720.0 - step and len(x) == round(720 / step)
        idx = np.round((720.0 * k + x) / step).astype(int) - lo
        np.testing.assert_array_equal(rpm, rad_s_to_rpm(w[idx]))  # the file's own values
        assert abs(rpm.mean() - 2700.0) < 0.01 * 2700.0, rpm.mean()  # the simulator's set speed
    assert "no cylinder pressure" in fig.axes[0].get_title()
    assert main(["plot", str(path), "--what", "pressure", "-o", str(tmp_path / "p.png")]) == 2
    assert "gives --what speed" in capsys.readouterr().err and not (tmp_path / "p.png").exists()


def test_an_angle_domain_import_draws_its_pressure_and_refuses_only_the_speed(files, tmp_path, capsys):
    path = files / "angle_p.mcap"
    csv = np.loadtxt(files / "angle.csv", delimiter=",", skiprows=1)  # cycle, angle, P1, P2, P3
    what, fig = plot_figure(path, args(cycle=3))
    assert what == "pressure"
    rows = csv[csv[:, 0] == 3]
    for c, line in enumerate(sorted((ln for ln in fig.axes[0].get_lines() if ln.get_label().startswith("cylinder")),
                                    key=lambda ln: ln.get_label())):
        assert line.get_label() == f"cylinder {c + 1}"
        np.testing.assert_array_equal(line.get_xdata(), rows[:, 1])
        np.testing.assert_allclose(line.get_ydata(), rows[:, 2 + c], rtol=0, atol=1e-9)  # the CSV's bar
    for w in WHATS["processed"]:
        out = tmp_path / f"{w}.png"
        rc = main(["plot", str(path), "--what", w, "-o", str(out)])
        err = capsys.readouterr().err
        if w == "speed":
            assert rc == 2 and "is an angle-domain import (pressure per crank angle), which has no crank speed" in err
            assert "--what pressure" in err and "--what pv" in err and not out.exists()
        else:
            assert rc == 0 and out.stat().st_size > 0, (w, err)
