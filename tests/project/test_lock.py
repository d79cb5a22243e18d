"""requirements.lock pins every dependency of pyproject.toml within its range.

A range changed in pyproject.toml without `make lock` fails here, before a fresh machine
installs something untested.
"""

import sys
from pathlib import Path

from packaging.markers import default_environment
from packaging.requirements import Requirement

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

ROOT = Path(__file__).resolve().parents[2]
LOCKED_EXTRAS = ("test", "lint", "tdms", "plot", "dbc", "batch", "mdf")  # `make lock`'s


def _canonical(name: str) -> str:
    return name.lower().replace("_", "-").replace(".", "-")


def _locked() -> dict[str, list[Requirement]]:
    pins: dict[str, list[Requirement]] = {}
    for line in (ROOT / "requirements.lock").read_text().splitlines():
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        req = Requirement(line)
        (spec,) = req.specifier  # exactly one `==` pin per line
        assert spec.operator == "==", line
        pins.setdefault(_canonical(req.name), []).append(req)
    return pins


def _applies(req: Requirement, env: dict) -> bool:
    return req.marker is None or req.marker.evaluate(env)


def test_every_requirement_is_pinned_within_its_range():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    wanted = [Requirement(r) for r in project["dependencies"]]
    for extra in LOCKED_EXTRAS:
        wanted += [Requirement(r) for r in project["optional-dependencies"][extra]]
    wanted = [r for r in wanted if _canonical(r.name) != project["name"]]  # crankpress[batch,mdf]: listed above
    pins = _locked()
    for version in ("3.10", "3.11", "3.12", "3.13"):
        env = dict(default_environment(), python_version=version, python_full_version=f"{version}.0")
        for req in wanted:
            if not _applies(req, env):
                continue
            chosen = [p for p in pins.get(_canonical(req.name), []) if _applies(p, env)]
            assert len(chosen) == 1, f"python {version}: {req.name} has {len(chosen)} pins in requirements.lock"
            (pin,) = chosen[0].specifier
            assert req.specifier.contains(pin.version, prereleases=True), (
                f"requirements.lock pins {req.name}=={pin.version}, outside pyproject's {req.specifier}: run make lock")


def test_lock_pins_a_single_version_per_environment():
    env = default_environment()
    for name, reqs in _locked().items():
        assert sum(_applies(r, env) for r in reqs) <= 1, name
