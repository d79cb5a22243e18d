"""Every error reaches the user in crankpress's words: the input named, no Python exception type;
what crankpress did not foresee is an "internal error" with its own exit status; warnings are notes."""

import json
import math
import time
import warnings

import numpy as np
import pytest

from crankpress.acquire.capture import record
from crankpress.acquire.sim.config import _BOUNDS, _SECTIONS, SimConfig, SimConfigError
from crankpress.acquire.sim.testbed import SimTestBed
from crankpress.acquire.sources import SourceError
from crankpress.cli import (
    ERROR_STATUS,
    INTERNAL_ERROR_STATUS,
    error_line,
    internal_error_line,
    is_internal_error,
    main,
    show_warning_as_note,
)
from crankpress.documents import MAX_NESTING, loads_json, loads_toml
from crankpress.model.io import ModelFileError, read_document

#: Names of Python's exception classes that must not reach the user for an input crankpress can name.
PYTHON_TYPES = ("IndexError", "RecursionError", "RuntimeError", "OverflowError", "MemoryError", "KeyError",
                "TypeError", "ValueError", "ZeroDivisionError", "Traceback", "maximum recursion")


@pytest.fixture(scope="module")
def recordings(tmp_path_factory):
    d = tmp_path_factory.mktemp("internal")
    record(SimTestBed(cycles=4, seed=5), d / "run.mcap", progress=False)
    record(SimTestBed(mode="coast_down"), d / "coast.mcap", progress=False)
    return d


def _one_error_line(capsys, *names) -> str:
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("error: "), err
    assert not any(t in err for t in PYTHON_TYPES), err
    for name in names:
        assert str(name) in err, err
    return err


def _deep_toml(key: str) -> str:
    return f"{key} = " + "[" * 5000 + "]" * 5000 + "\n"


@pytest.mark.parametrize("where", ["engine", "mapping", "sim"])
def test_deeply_nested_toml_is_named(recordings, tmp_path, capsys, where):
    bad = tmp_path / f"{where}.toml"
    if where == "engine":
        bad.write_text("[engine]\n" + _deep_toml("cylinders"))
        argv = ["process", str(recordings / "run.mcap"), "--engine", str(bad), "-o", str(tmp_path / "p.mcap")]
    elif where == "mapping":
        bad.write_text("[time]\n" + _deep_toml("column"))
        csv = tmp_path / "bench.csv"
        csv.write_text("t,p\n0,1\n")
        argv = ["import", str(csv), "--map", str(bad), "-o", str(tmp_path / "i.mcap")]
    else:
        bad.write_text("[engine]\n" + _deep_toml("bore_m"))
        argv = ["record", "--config", str(bad), "--cycles", "2", "-o", str(tmp_path / "r.mcap"), "-q"]
    assert main(argv) == ERROR_STATUS
    err = _one_error_line(capsys, bad)
    assert f"nested more than {MAX_NESTING}" in err
    assert not list(tmp_path.glob("*.mcap*"))


def test_deeply_nested_json_calibration_is_named(recordings, tmp_path, capsys):
    bad = tmp_path / "enc.json"
    bad.write_text('{"marks": ' + "[" * 100_000 + "]" * 100_000 + "}")
    assert main(["process", str(recordings / "run.mcap"), "--encoder", str(bad), "-o", str(tmp_path / "p.mcap")]) \
        == ERROR_STATUS
    assert f"nested more than {MAX_NESTING}" in _one_error_line(capsys, bad)


def test_deeply_nested_model_json_is_a_model_file_error(tmp_path):
    bad = tmp_path / "m.json"
    bad.write_text("[" * 100_000 + "]" * 100_000)
    with pytest.raises(ModelFileError, match=rf"m\.json: not JSON \(nested more than {MAX_NESTING}"):
        read_document(bad)


def test_nesting_limit_counts_brackets_outside_strings_only():
    at_limit = "[" * MAX_NESTING + "]" * MAX_NESTING
    assert loads_json(at_limit) == loads_json(json.dumps(json.loads(at_limit)))
    with pytest.raises(json.JSONDecodeError, match="char 64"):
        loads_json("[" + at_limit + "]")
    assert loads_json(json.dumps({"s": "[" * 500})) == {"s": "[" * 500}  # brackets in a string do not nest
    text = 'a = "[[[[" # ' + "[" * 500 + "\nb = '''" + "{" * 300 + "'''\n"
    assert loads_toml(text) == {"a": "[[[[", "b": "{" * 300}
    with pytest.raises(ValueError, match="nested more than"):  # dotted table names nest without brackets
        loads_toml("[" + ".".join(["k"] * (MAX_NESTING + 1)) + "]\nv = 1\n")


def test_calibrate_min_speed_above_the_top_speed_is_named(recordings, tmp_path, capsys):
    """--min-speed is a fraction of the top speed: 2 is refused as an option, before any work."""
    with pytest.raises(SystemExit) as exit_:
        main(["calibrate", str(recordings / "coast.mcap"), "--min-speed", "2", "-o", str(tmp_path / "e.json")])
    assert exit_.value.code == ERROR_STATUS
    err = capsys.readouterr().err
    assert "--min-speed" in err and "must be a finite number > 0 and <= 1" in err and "Traceback" not in err
    assert not (tmp_path / "e.json").exists()


@pytest.mark.parametrize(("toml", "key"), [
    ("[encoder]\nppr = 0\n", "encoder.ppr = 0"),
    ("[engine]\nbore_m = 79.0\n", "engine.bore_m = 79"),
    ("[crank_train]\nstep_s = 0.0\n", "crank_train.step_s = 0"),
    ("[dyno]\npreroll_s = inf\n", "dyno.preroll_s = inf: must be a finite number"),
    ("[combustion]\npolytropic_n = nan\n", "combustion.polytropic_n = nan: must be a finite number"),
    ("[adc]\nbits = 64\n", "adc.bits = 64"),
    ("[engine]\nn_cylinders = 4\n", "engine.firing_tdc_deg = [0.0, 240.0, 480.0]: need n_cylinders = 4"),
])
def test_sim_config_out_of_range_names_key_and_file(tmp_path, capsys, toml, key):
    cfg = tmp_path / "bed.toml"
    cfg.write_text(toml)
    t0 = time.perf_counter()
    assert main(["record", "--config", str(cfg), "--cycles", "4", "-o", str(tmp_path / "r.mcap"), "-q"]) == ERROR_STATUS
    assert time.perf_counter() - t0 < 30  # refused on load, not after minutes of simulation
    err = _one_error_line(capsys, cfg)
    assert key in err
    assert not list(tmp_path.glob("r.mcap*"))


def test_every_number_of_the_sim_config_has_a_range_the_defaults_lie_in():
    defaults = SimConfig()
    for name, cls in _SECTIONS.items():
        for f in cls.__dataclass_fields__.values():
            value = getattr(getattr(defaults, name), f.name)
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                continue
            lo, hi, why = _BOUNDS[f"{name}.{f.name}"]
            assert lo <= value <= hi and why, (name, f.name)
            for bad in (lo - abs(lo) * 0.5 - 1, hi + abs(hi) + 1):
                with pytest.raises(SimConfigError, match=rf"{name}\.{f.name} = "):
                    SimConfig.from_dict({name: {f.name: type(value)(bad)}})


def test_other_engines_within_the_ranges_still_load():
    """A four-cylinder 1.8 l, a single-cylinder research engine and a large six-cylinder diesel."""
    for engine in ({"bore_m": 0.0805, "stroke_m": 0.0882, "conrod_m": 0.1436, "compression_ratio": 10.5,
                    "n_cylinders": 4, "firing_tdc_deg": [0.0, 180.0, 540.0, 360.0]},
                   {"bore_m": 0.092, "stroke_m": 0.09, "conrod_m": 0.16, "n_cylinders": 1, "firing_tdc_deg": [0.0]},
                   {"bore_m": 0.32, "stroke_m": 0.4, "conrod_m": 0.9, "compression_ratio": 17.0, "n_cylinders": 6,
                    "firing_tdc_deg": [0.0, 480.0, 240.0, 600.0, 120.0, 360.0]}):
        cfg = SimConfig.from_dict({"engine": engine, "adc": {"channels": ["p_cyl1", "p_man"]}})
        assert cfg.engine.n_cylinders == engine["n_cylinders"]


def test_a_stalling_simulation_ends_with_a_named_error_in_seconds():
    """A 79 m bore (a length in mm entered as m), let past the load-time check: the crank train
    stalls in the pre-roll; the simulator notices by the simulated time it has used, not after minutes."""
    cfg = SimConfig()
    object.__setattr__(cfg.engine, "bore_m", 79.0)  # what validation refuses: the run-time guard behind it
    t0 = time.perf_counter()
    with pytest.raises(SourceError, match="the simulated engine cannot run with this configuration.*pre-roll"):
        for _ in SimTestBed(cfg, cycles=4).blocks():
            pass
    assert time.perf_counter() - t0 < 60


def test_internal_error_is_named_as_such_with_its_own_status():
    try:
        [][1]
    except IndexError as exc:
        assert is_internal_error(exc)
        assert error_line(exc) == "IndexError: list index out of range"
    try:
        int(math.nan)
    except ValueError as exc:  # a ValueError raised by Python, not by a `raise` of crankpress
        assert is_internal_error(exc)
    for exc in (OverflowError("x"), ZeroDivisionError("y"), MemoryError(), RecursionError("z")):
        assert not is_internal_error(exc)
        assert type(exc).__name__ not in error_line(exc)
    assert "overflowed" in error_line(OverflowError("math range error"))
    assert INTERNAL_ERROR_STATUS not in (0, ERROR_STATUS, 130)


def test_internal_error_line_names_the_command_and_the_input():
    try:
        {}["k"]
    except KeyError as exc:
        line = internal_error_line(error_line(exc), "info", ["r.mcap"])
    assert line.startswith("internal error in crankpress info on r.mcap: KeyError: 'k'; please report it")
    assert line.endswith("with --debug")


def test_warning_is_a_one_line_note_without_source_path(capsys, tmp_path):
    show_warning_as_note(RuntimeWarning("invalid value\n encountered in divide"), RuntimeWarning,
                         "/some/where/file.py", 123)
    assert capsys.readouterr().err == "note: invalid value encountered in divide\n"
    before = warnings.showwarning
    assert main(["sim-config", "-o", str(tmp_path / "x.toml")]) == 0
    assert warnings.showwarning is before  # main puts the caller's hook back


def test_figures_of_a_cylinder_without_any_value_are_nan_without_a_warning():
    """Partial indication: cylinder 2 has no measured Pmax in any cycle; the evaluation's COV
    and the viewer's per-cycle means are NaN there, silently (numpy would warn "Mean of empty
    slice" with its source path)."""
    from crankpress.model.evaluate import CycleErrors, summarise
    from crankpress.process.metrics import nanmean

    pm = np.array([[40.0, np.nan], [44.0, np.nan], [42.0, np.nan], [41.0, np.nan]])
    errors = CycleErrors(pmax_meas_bar=pm, pmax_pred_bar=pm * 1.01, theta_meas_deg=np.full(pm.shape, 12.0),
                         theta_pred_deg=np.full(pm.shape, 12.5), mse_bar2=np.ones(pm.shape))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        out = summarise(errors)
        rows = nanmean(np.full((3, 2), np.nan), axis=1)
    assert np.all(np.isnan(rows))
    cov_pct = np.std(pm[:, 0]) / np.mean(pm[:, 0]) * 100.0
    assert [v for k, v in out.items() if "cov" in k.lower()][0] == pytest.approx(cov_pct)


def test_overflowing_engine_description_is_named(recordings, tmp_path, capsys):
    """``bore_mm = 1e300``: an error naming the engine file, in words (an OverflowError inside
    the geometry, or the description's own range check refusing it first)."""
    engine = tmp_path / "e.toml"
    assert main(["engine-config", "-o", str(engine)]) == 0
    engine.write_text(engine.read_text().replace("bore_mm = 79.0", "bore_mm = 1e300"))
    capsys.readouterr()
    assert main(["process", str(recordings / "run.mcap"), "--engine", str(engine), "-o", str(tmp_path / "p.mcap"),
                 "-q"]) == ERROR_STATUS
    last = capsys.readouterr().err.strip().splitlines()[-1]
    assert last.startswith("error: ") and str(engine) in last, last
    assert not any(t in last for t in PYTHON_TYPES), last
    assert not list(tmp_path.glob("p.mcap*"))
