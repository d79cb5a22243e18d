"""The docs name files and modules that exist: every repository path in backticks
(`process/offline.py`, `tests/...`, `bench/...`) is a file or folder of the checkout, and
every `crankpress.<module>` named is a module of the installed package (or an attribute of
one). A move or a rename that leaves the docs behind fails here."""

import importlib
import importlib.util
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
DOCS = sorted([*ROOT.glob("*.md"), *(ROOT / "docs").glob("*.md"), ROOT / "recordings" / "README.md"])
TOP = ("core", "acquire", "process", "model", "viz", "tests", "bench", "docs", "recordings", ".ci")
#: a path in backticks: a top-level folder, then path characters, ending in a file name or "/"
PATH = re.compile(r"`((?:" + "|".join(re.escape(t) for t in TOP) + r")/[\w./-]*)`")
MODULE = re.compile(r"`(crankpress(?:\.\w+)+)")
#: generated outputs the docs mention (written by commands, not in git)
GENERATED = ("recordings/demo", "recordings/nominal", "recordings/coastdown", "bench/out", "docs/img/")
#: names that look like modules and are not: the sources' entry-point group, the protobuf
#: package of the recording format, the model file's format tag
NOT_MODULES = ("crankpress.sources", "crankpress.v1", "crankpress.narx")


def _paths(text: str):
    for m in PATH.finditer(text):
        path = m.group(1).rstrip(".")
        if any(ch in path for ch in "*<>{}") or path.startswith(GENERATED):
            continue
        yield path.split(":")[0]


def _exists(path: str) -> bool:
    """A file or folder, or ``folder/module.attr`` naming something defined in ``folder/module.py``."""
    if (ROOT / path).exists():
        return True
    module, _, attr = path.rpartition(".")
    source = ROOT / f"{module}.py"
    return bool(module) and source.is_file() and re.search(
        rf"^\s*(def|class)\s+{re.escape(attr)}\b|^\s*{re.escape(attr)}\s*[:=]", source.read_text(), re.M) is not None


def _resolves(name: str) -> bool:
    if name.startswith(NOT_MODULES):
        return True
    if name.startswith("crankpress.__main__"):  # importing it holds SIGINT for the rest of this process
        attr = name[len("crankpress.__main__"):].lstrip(".").split(".")[0]
        source = (ROOT / "core" / "__main__.py").read_text()
        return not attr or re.search(rf"^\s*(def|class)\s+{re.escape(attr)}\b|^{re.escape(attr)}\s*[:=]",
                                     source, re.M) is not None
    parts = name.split(".")
    for i in range(len(parts), 0, -1):
        module = ".".join(parts[:i])
        try:
            spec = importlib.util.find_spec(module)
        except ModuleNotFoundError:
            spec = None
        if spec is None:
            continue
        obj = importlib.import_module(module)
        for attr in parts[i:]:
            if not hasattr(obj, attr):
                return False
            obj = getattr(obj, attr)
        return True
    return False


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_path_in_the_docs_exists(doc):
    missing = sorted({p for p in _paths(doc.read_text()) if not _exists(p)})
    assert missing == [], f"{doc.relative_to(ROOT)} names files that do not exist: {missing}"


@pytest.mark.parametrize("doc", [d for d in DOCS if d.name != "CHANGELOG.md"],  # history names old modules
                         ids=lambda p: str(p.relative_to(ROOT)))
def test_every_module_in_the_docs_exists(doc):
    names = sorted({m.group(1).rstrip(".") for m in MODULE.finditer(doc.read_text())})
    missing = [n for n in names if not _resolves(n)]
    assert missing == [], f"{doc.relative_to(ROOT)} names modules or attributes that do not exist: {missing}"


def test_the_checks_see_paths_and_modules():
    text = "`process/offline.py`, `tests/nothing_here.py`, `crankpress.process.offline.process_recording`"
    assert list(_paths(text)) == ["process/offline.py", "tests/nothing_here.py"]
    assert _exists("process/offline.process_recording") and not _exists("process/offline.nothing_here")
    assert _resolves("crankpress.process.offline.process_recording")
    assert not _resolves("crankpress.process.offline.no_such_function")
    assert not _resolves("crankpress.no_such_module")
