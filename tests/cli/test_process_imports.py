"""``crankpress process`` with its filter designs in the design cache imports none of scipy's
modules (process/design_cache.py): a fresh interpreter runs the command and lists ``sys.modules``.
The first run (an empty cache) designs with scipy and fills the cache; both runs write the same bytes.

numba itself imports the ``scipy`` package; ``scipy.linalg`` (0.13-0.2 s) stays out too: numba's BLAS
probe is passed at start-up (core/numba_start.py) and no kernel of the chain calls BLAS or LAPACK.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

#: scipy modules the processing used to import (filter designs, splines, and what they pull in).
SCIPY_DESIGN_MODULES = ("scipy.signal", "scipy.interpolate", "scipy.stats", "scipy.special", "scipy.optimize")

_RUN = ("import json, runpy, sys\nsys.argv = ['crankpress', *json.loads(sys.argv[1])]\n"
        "try:\n    runpy.run_module('crankpress', run_name='__main__')\nexcept SystemExit as exc:\n"
        "    assert not exc.code, exc.code\n"
        "print(json.dumps(sorted(sys.modules)))")


@pytest.fixture(scope="module")
def recordings(tmp_path_factory):
    """A coast-down and its encoder table, 12 fired cycles, and a 60-2 tooth wheel recording of 10 cycles."""
    from crankpress.acquire.capture import record
    from crankpress.acquire.sim.testbed import SimTestBed
    from crankpress.cli import main

    d = tmp_path_factory.mktemp("no_scipy")
    record(SimTestBed(mode="coast_down"), d / "coast.mcap", progress=False)
    record(SimTestBed(speed_rpm=1500, load_nm=20, cycles=12, seed=4), d / "run.mcap", progress=False)
    assert main(["calibrate", str(d / "coast.mcap"), "-o", str(d / "enc.json"), "-q"]) == 0
    assert main(["record", "--source", "sim-teeth", "--cycles", "10", "-o", str(d / "teeth.mcap"), "-q"]) == 0
    return d


def process_modules(argv: list[str], cache_dir) -> set[str]:
    """``sys.modules`` after ``crankpress ARGV`` in a fresh interpreter with the design cache ``cache_dir``."""
    env = {**os.environ, "CRANKPRESS_CACHE_DIR": str(cache_dir)}
    out = subprocess.run([sys.executable, "-c", _RUN, json.dumps(argv)], capture_output=True, text=True,
                         env=env, timeout=300)
    assert out.returncode == 0, out.stderr
    return set(json.loads(out.stdout.splitlines()[-1]))


def scipy_design_modules(modules: set[str]) -> list[str]:
    return sorted(m for m in SCIPY_DESIGN_MODULES if any(k == m or k.startswith(m + ".") for k in modules))


@pytest.mark.slow
@pytest.mark.parametrize("case", ["encoder", "teeth"])
def test_process_with_its_designs_cached_imports_no_scipy_module(recordings, tmp_path, case):
    d = recordings
    if case == "encoder":
        argv = ["process", str(d / "run.mcap"), "--encoder", str(d / "enc.json"), "-q", "--overwrite"]
    else:
        argv = ["process", str(d / "teeth.mcap"), "-q", "--overwrite"]
    cache = tmp_path / "cache"
    first = process_modules([*argv, "-o", str(tmp_path / "first.mcap")], cache)
    assert "scipy.signal" in first  # an empty cache: designed by scipy ...
    assert sorted(p.name.split("-")[0] for p in (cache / "designs").iterdir()) == [
        "grid_fir", "order_filter_constants", "order_filter_sos"]  # ... and kept
    second = process_modules([*argv, "-o", str(tmp_path / "second.mcap")], cache)
    assert "crankpress.process.pipeline" in second  # the chain ran
    assert scipy_design_modules(second) == []
    assert sorted(m for m in second if m == "scipy.linalg" or m.startswith("scipy.linalg.")) == []
    assert (tmp_path / "first.mcap").read_bytes() == (tmp_path / "second.mcap").read_bytes()


@pytest.mark.slow
def test_warm_leaves_the_designs_of_a_36_tooth_wheel(tmp_path):
    """``warm``'s 36-2-1 steps fill the cache with the designs every wheel of 36 pitch positions uses:
    a 36-1 wheel (its own gap pattern, another speed) is then processed without scipy's designs."""
    from crankpress.cli import main
    from crankpress.cli.warm import warm_steps

    cache = tmp_path / "cache"
    steps = dict(warm_steps(tmp_path))
    assert main([*steps["record a 36-2-1 wheel"], "-q"]) == 0
    process_modules([*steps["process a 36-2-1 wheel"], "-q"], cache)  # a fresh interpreter: no design in memory
    assert len(list((cache / "designs").iterdir())) >= 2
    assert main(["record", "--source", "sim-teeth", "--crank-wheel", "36-1", "--rpm", "1700", "--cycles", "8",
                 "-o", str(tmp_path / "w36_1.mcap"), "-q"]) == 0
    modules = process_modules(["process", str(tmp_path / "w36_1.mcap"), "-o", str(tmp_path / "out.mcap"), "-q"],
                              cache)
    assert "crankpress.process.pipeline" in modules  # the chain ran
    assert scipy_design_modules(modules) == []
