"""The ``>>>`` examples in the docstrings of every ``crankpress`` module run and print what they say.

The stage folders install under other names (``acquire/`` -> ``crankpress.acquire``, ...), so
``pytest --doctest-modules`` on the folders would import them under the wrong names.
Instead every module of the *installed* package is imported by its real name and run
through :mod:`doctest`. With an editable install ``crankpress.__path__`` holds only
``core/`` (the finder maps the subpackages elsewhere), so the walk starts from every
package that ``pyproject.toml`` installs, not from ``crankpress.__path__`` alone.
"""

import doctest
import functools
import importlib
import io
import pkgutil
from pathlib import Path

import pytest

try:
    import tomllib
except ImportError:  # Python 3.10
    import tomli as tomllib

ROOT = Path(__file__).resolve().parents[2]
OPTIONS = doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE

#: Modules whose examples are known not to run yet, with the reason (reviewed, not silent).
KNOWN_FAILING: dict[str, str] = {}


def installed_packages() -> list[str]:
    with open(ROOT / "pyproject.toml", "rb") as f:
        return list(tomllib.load(f)["tool"]["setuptools"]["packages"])


def module_names() -> list[str]:
    names = set()
    for pkg_name in installed_packages():
        pkg = importlib.import_module(pkg_name)
        names.add(pkg_name)
        for info in pkgutil.walk_packages(pkg.__path__, pkg_name + "."):
            names.add(info.name)
    # __main__ runs the command line on import
    return sorted(n for n in names if n.rsplit(".", 1)[-1] != "__main__")


MODULES = module_names()


@functools.cache
def run_doctests(name: str):
    """(failed, attempted, report) of the docstring examples of module ``name``."""
    module = importlib.import_module(name)
    finder = doctest.DocTestFinder(exclude_empty=True)
    out = io.StringIO()
    runner = doctest.DocTestRunner(optionflags=OPTIONS)
    for test in finder.find(module, name):
        runner.run(test, out=out.write)
    failed, attempted = runner.summarize(verbose=False)
    return failed, attempted, out.getvalue()


def test_the_walk_finds_every_stage():
    for name in ("crankpress.cli", "crankpress.recording.recorder", "crankpress.acquire.sim.testbed",
                 "crankpress.process.teeth", "crankpress.model.ragd", "crankpress.viz.blueprint"):
        assert name in MODULES
    assert set(KNOWN_FAILING) <= set(MODULES), "a known-failing module is gone: drop it from KNOWN_FAILING"


@pytest.mark.parametrize("name", [
    pytest.param(n, marks=pytest.mark.xfail(reason=KNOWN_FAILING[n], strict=False)) if n in KNOWN_FAILING else n
    for n in MODULES
])
@pytest.mark.slow
def test_module_doctests(name):
    failed, _, report = run_doctests(name)
    assert failed == 0, report


def test_examples_are_collected():
    """The examples exist and are run (a broken walk or finder would pass vacuously)."""
    attempted = {name: run_doctests(name)[1] for name in MODULES if name not in KNOWN_FAILING}
    assert sum(attempted.values()) > 0
    for name in ("crankpress.acquire.sampled_edges", "crankpress.acquire.can_stream", "crankpress.recording.recorder",
                 "crankpress.process.teeth", "crankpress.model.ragd", "crankpress.model.io",
                 "crankpress.model.evaluate", "crankpress.model.narx"):
        assert attempted[name] > 0, f"no examples run in {name}"
