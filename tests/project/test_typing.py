"""Every public function and method of the annotated modules carries type annotations.

A public name has no leading underscore and lives in a module without one. The list of
modules grows as the rest of the tree is annotated; a new unannotated public function in a
listed module fails here (mypy, in ``make lint``, checks that the annotations agree).
"""

import importlib
import inspect
from pathlib import Path

import pytest

ANNOTATED_MODULES = [
    "crankpress",
    "crankpress.cli",
    "crankpress.cli.batch",
    "crankpress.cli.can_results",
    "crankpress.cli.model",
    "crankpress.cli.options",
    "crankpress.cli.plot",
    "crankpress.cli.engine",
    "crankpress.cli.export",
    "crankpress.cli.process",
    "crankpress.cli.record",
    "crankpress.cli.recordings",
    "crankpress.cli.signals",
    "crankpress.cli.tdc",
    "crankpress.cli.viewer",
    "crankpress.background",
    "crankpress.conventions",
    "crankpress.documents",
    "crankpress.number_format",
    "crankpress.numba_start",
    "crankpress.stop_signals",
    "crankpress.wording",
    "crankpress.progress",
    "crankpress.cli.warm",
    "crankpress.plausibility",
    "crankpress.engine",
    "crankpress.engine_description",
    "crankpress.wheel",
    "crankpress.cli.demo",
    "crankpress.cli.study",
    "crankpress.cli.study_report",
    "crankpress.cli.study_settings",
    "crankpress.cli.model_defaults",
    "crankpress.recording",
    "crankpress.recording.blocks",
    "crankpress.recording.codec",
    "crankpress.recording.decoder",
    "crankpress.recording.info",
    "crankpress.recording.mcap_writer",
    "crankpress.recording.output",
    "crankpress.recording.reader",
    "crankpress.recording.recorder",
    "crankpress.recording.recover",
    "crankpress.recording.scan",
    "crankpress.recording.schema",
    "crankpress.acquire",
    "crankpress.acquire.angle_import",
    "crankpress.acquire.can_frames",
    "crankpress.acquire.can_import",
    "crankpress.acquire.can_source",
    "crankpress.acquire.can_stream",
    "crankpress.acquire.capture",
    "crankpress.acquire.csv_import",
    "crankpress.acquire.import_map",
    "crankpress.acquire.mdf_import",
    "crankpress.acquire.nidaqmx_source",
    "crankpress.acquire.sampled_edges",
    "crankpress.acquire.sources",
    "crankpress.acquire.tdms_import",
    "crankpress.acquire.text_table",
    "crankpress.acquire.sim",
    "crankpress.acquire.sim.combustion",
    "crankpress.acquire.sim.config",
    "crankpress.acquire.sim.dynamics",
    "crankpress.acquire.sim.ecu",
    "crankpress.acquire.sim.motored",
    "crankpress.acquire.sim.pickup",
    "crankpress.acquire.sim.sensors",
    "crankpress.acquire.sim.teeth_source",
    "crankpress.acquire.sim.testbed",
    "crankpress.process",
    "crankpress.process.adc",
    "crankpress.process.angle_domain",
    "crankpress.process.batch",
    "crankpress.process.calibration",
    "crankpress.process.can_results",
    "crankpress.process.cam",
    "crankpress.process.coalesce",
    "crankpress.process.cycle_store",
    "crankpress.process.cycle_table",
    "crankpress.process.cycles",
    "crankpress.process.dataset",
    "crankpress.process.derived",
    "crankpress.process.design_cache",
    "crankpress.process.edges",
    "crankpress.process.flags",
    "crankpress.process.iir",
    "crankpress.process.interp",
    "crankpress.process.kinematics",
    "crankpress.process.knock",
    "crankpress.process.misfire",
    "crankpress.process.merging",
    "crankpress.process.mdf_export",
    "crankpress.process.metrics",
    "crankpress.process.offline",
    "crankpress.process.order_filter",
    "crankpress.process.pegging",
    "crankpress.process.phase",
    "crankpress.process.pipeline",
    "crankpress.process.pressure",
    "crankpress.process.revolutions",
    "crankpress.process.saturation",
    "crankpress.process.simd",
    "crankpress.process.state",
    "crankpress.process.synthesis",
    "crankpress.process.tdc",
    "crankpress.process.teeth",
    "crankpress.process.tooth_calibration",
    "crankpress.process.tooth_map",
    "crankpress.model",
    "crankpress.model._jit",
    "crankpress.model.baselines",
    "crankpress.model.estimator",
    "crankpress.model.evaluate",
    "crankpress.model.io",
    "crankpress.model.kernels",
    "crankpress.model.coupling",
    "crankpress.model.driveline",
    "crankpress.model.map_check",
    "crankpress.model.multi",
    "crankpress.model.narx",
    "crankpress.model.predict",
    "crankpress.model.ragd",
    "crankpress.model.workflow",
    "crankpress.model.uncertainty",
    "crankpress.viz",
    "crankpress.viz.blueprint",
    "crankpress.viz.combustion",
    "crankpress.viz.log_blocks",
    "crankpress.viz.log_combustion",
    "crankpress.viz.log_model",
    "crankpress.viz.paths",
    "crankpress.viz.plot",
    "crankpress.viz.stream",
]


def _python_function(obj):
    """The plain Python function behind ``obj`` (numba dispatchers keep it as ``py_func``), or None."""
    obj = getattr(obj, "py_func", obj)
    if isinstance(obj, (staticmethod, classmethod)):
        obj = obj.__func__
    if isinstance(obj, property):
        obj = obj.fget
    return obj if inspect.isfunction(obj) else None


def public_functions(module):
    """(qualified name, function) of every public function and method defined in ``module``."""
    found = []
    for name, obj in vars(module).items():
        if name.startswith("_"):
            continue
        if inspect.isclass(obj) and obj.__module__ == module.__name__:
            for attr, member in vars(obj).items():
                if attr.startswith("_") and attr != "__init__":
                    continue
                fn = _python_function(member)
                if fn is not None and fn.__module__ == module.__name__:
                    found.append((f"{name}.{attr}", fn))
            continue
        fn = _python_function(obj)
        if fn is not None and fn.__module__ == module.__name__:
            found.append((name, fn))
    return found


def missing_annotations(fn, *, method):
    """The names (``return`` included) of ``fn``'s parameters that carry no annotation."""
    sig = inspect.signature(fn)
    missing = [p.name for i, p in enumerate(sig.parameters.values())
               if p.annotation is inspect.Parameter.empty and not (method and i == 0 and p.name in ("self", "cls"))]
    if sig.return_annotation is inspect.Signature.empty:
        missing.append("return")
    return missing


@pytest.mark.parametrize("module_name", ANNOTATED_MODULES)
def test_public_functions_are_annotated(module_name):
    module = importlib.import_module(module_name)
    functions = public_functions(module)
    gaps = {}
    for name, fn in functions:
        missing = missing_annotations(fn, method="." in name)
        if missing:
            gaps[name] = missing
    assert not gaps, f"{module_name}: unannotated parameters or returns: {gaps}"


def test_the_walk_sees_methods_and_jitted_kernels():
    """The walk is not vacuous: it finds classes' methods and the Python function of a numba kernel."""
    import numba

    names = [n for n, _ in public_functions(importlib.import_module("crankpress.recording.output"))]
    assert {"check_output", "AtomicOutput.__init__", "AtomicOutput.commit"} <= set(names)

    def bare(x, y: int):
        return x

    kernel = numba.njit(bare)  # not compiled until called
    assert _python_function(kernel) is bare
    assert missing_annotations(_python_function(kernel), method=False) == ["x", "return"]


def _setuptools_table():
    """``[tool.setuptools]`` of pyproject.toml (the packages and their folders)."""
    import sys

    if sys.version_info >= (3, 11):
        import tomllib
    else:  # pragma: no cover
        import tomli as tomllib

    return tomllib.loads((_ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]


_ROOT = Path(__file__).resolve().parents[2]


def test_every_module_of_the_packages_is_listed():
    """ANNOTATED_MODULES is the whole installed tree (``python -m crankpress`` aside, which runs
    the command on import): a new module is annotated from its first commit."""
    import pkgutil

    found = set()
    for package in _setuptools_table()["packages"]:
        found.add(package)
        path = importlib.import_module(package).__path__
        found |= {f"{package}.{m.name}" for m in pkgutil.iter_modules(path) if not m.ispkg}
    assert len(found) > 80
    assert found - {"crankpress.__main__"} == set(ANNOTATED_MODULES)


def test_every_package_ships_its_py_typed_marker():
    """PEP 561: each installed package has a ``py.typed`` file, declared as its package data."""
    root = _ROOT
    setuptools = _setuptools_table()
    dirs = setuptools["package-dir"]
    assert len(setuptools["packages"]) == 8
    for package in setuptools["packages"]:
        assert "py.typed" in setuptools["package-data"].get(package, []), package
        head = max((p for p in dirs if package == p or package.startswith(p + ".")), key=len)
        folder = root / dirs[head] / package[len(head):].lstrip(".").replace(".", "/")
        assert (folder / "py.typed").is_file(), folder
