"""Who may import whom (docs/architecture.md, "Layers"), checked on every module's source.

Every ``import`` and ``from ... import`` (also the ones inside functions) is resolved to an
absolute ``crankpress.*`` name and checked against the layer table. A stage package that
imports the command line, viz or another stage's adapters fails here with file and line.
"""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
FOLDERS = {"core": "crankpress", "acquire": "crankpress.acquire", "process": "crankpress.process",
           "model": "crankpress.model", "viz": "crankpress.viz"}

#: Layer of a module (by name prefix; the longest match wins) -> the layers it may import.
LAYER_OF = {
    "crankpress": "base",  # crankpress/__init__, conventions, engine
    "crankpress.recording": "recording",
    "crankpress.acquire": "acquire",
    "crankpress.process": "process",
    "crankpress.model": "model",
    "crankpress.viz": "viz",
    "crankpress.cli": "front",
    "crankpress.__main__": "front",
}
MAY_IMPORT = {
    "base": {"base"},
    "recording": {"base", "recording"},
    "acquire": {"base", "recording", "acquire"},
    "process": {"base", "recording", "process"},
    "model": {"base", "recording", "process", "model"},
    "viz": {"base", "recording", "viz"},
    "front": {"base", "recording", "acquire", "process", "model", "viz", "front"},
}
#: Standard-library modules only the front door uses.
FRONT_ONLY = {"argparse"}


def layer(module: str) -> str:
    best = max((p for p in LAYER_OF if module == p or module.startswith(p + ".")), key=len)
    return LAYER_OF[best]


def module_files():
    for folder, package in FOLDERS.items():
        for path in sorted((ROOT / folder).rglob("*.py")):
            rel = path.relative_to(ROOT / folder).with_suffix("")
            parts = [p for p in rel.parts if p != "__init__"]
            name = ".".join([package, *parts])
            yield path, name, path.name == "__init__.py"


def imports(source: str, module: str, is_package: bool):
    """(line, absolute module name) of every import in ``source``."""
    package = module if is_package else module.rpartition(".")[0]
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield node.lineno, alias.name
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            yield node.lineno, target
            for alias in node.names:  # `from crankpress import viz` imports a package
                sub = f"{target}.{alias.name}"
                if sub.split(".")[:2] != target.split(".")[:2] and target == "crankpress":
                    yield node.lineno, sub


def violations(source: str, module: str, is_package: bool = False, where: str = "") -> list[str]:
    mine = layer(module)
    found = []
    for line, target in imports(source, module, is_package):
        top = target.split(".")[0]
        if top in FRONT_ONLY and mine != "front":
            found.append(f"{where}:{line}: {module} ({mine}) imports {target} (command line only)")
        if top == "crankpress" and target != "crankpress":
            theirs = layer(target)
            if theirs not in MAY_IMPORT[mine]:
                found.append(f"{where}:{line}: {module} ({mine}) imports {target} ({theirs})")
    return found


def test_no_import_runs_against_the_layers():
    problems = []
    for path, name, is_package in module_files():
        problems += violations(path.read_text(), name, is_package, str(path.relative_to(ROOT)))
    assert not problems, "imports against the layers:\n" + "\n".join(problems)


def test_every_module_has_a_layer():
    names = [name for _, name, _ in module_files()]
    assert len(names) > 60
    for name in names:
        assert layer(name) in MAY_IMPORT


@pytest.mark.parametrize(("module", "source"), [
    ("crankpress.process.offline", "from ..viz.stream import open_viewer"),
    ("crankpress.process.offline", "from ..acquire.sources import Source"),
    ("crankpress.model.workflow", "def f():\n    from crankpress.cli import main"),
    ("crankpress.viz.playback", "from ..process.pipeline import run"),
    ("crankpress.acquire.capture", "import argparse"),
    ("crankpress.recording.reader", "from ..process import dataset"),
    ("crankpress.acquire.sim.testbed", "from crankpress import viz"),
])
def test_the_check_catches(module, source):
    assert violations(source, module)


@pytest.mark.parametrize(("module", "source"), [
    ("crankpress.model.predict", "from ..process.dataset import load_cycles"),
    ("crankpress.cli.process", "import argparse\nfrom ..viz.stream import open_viewer"),
    ("crankpress.recording.recorder", "from .. import FORMAT_VERSION\nfrom ..conventions import ns_from_s"),
])
def test_the_check_allows(module, source):
    assert not violations(source, module)
