"""Filter designs computed by scipy once, then read back from a plain-data cache.

The processing designs its filters with scipy (the order filter's Chebyshev type II
sections and their steady state, the pressure grid's Kaiser FIR). Importing ``scipy.signal``
costs about a second, more than processing a short recording, while the designs are a few
dozen numbers that depend only on their parameters. :func:`design` therefore keeps each
design in a JSON file in the user's cache folder (:func:`cache_folder`) and imports scipy
only on a miss: the first run with new parameters computes the design with scipy and writes
it (atomically), later runs read it back. Floats are stored as ``float.hex``, so a design read
back is scipy's to the bit; an entry is keyed by its parameters, by the versions of scipy and
NumPy that computed it and by the CPU (:func:`_computed_by`), so an update or another kind of
machine sharing the folder computes it again. A cache that cannot be
written (a read-only home) or an entry that cannot be read only costs the scipy import.

Why a cache and not a NumPy port of the designs: scipy's ``cheby2``/``zpk2sos`` (complex
pole pairing and ordering), ``sosfilt_zi`` (a LAPACK solve per section) and the Kaiser window
(``scipy.special.i0``, which ``numpy.i0`` does not equal to the bit) would each need a port
that follows scipy's floating-point steps exactly, for every parameter set a user can ask for,
and again for every scipy release that changes them; the cache is scipy's own result.

``crankpress warm`` runs ``process`` on a fired and on a tooth-wheel recording, which fills the
cache with the default designs.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
from collections.abc import Callable, Mapping
from pathlib import Path

import numpy as np

__all__ = ["design", "design_array", "cache_folder", "CACHE_ENV"]

#: Environment variable naming the cache folder (default: ``$XDG_CACHE_HOME/crankpress``,
#: else ``~/.cache/crankpress``).
CACHE_ENV = "CRANKPRESS_CACHE_DIR"

#: Layout of a cache entry; a change makes every older entry a miss.
_FORMAT = 1

Values = dict[str, "np.ndarray | int"]


def cache_folder() -> Path:
    """Folder of the design cache: ``$CRANKPRESS_CACHE_DIR``, ``$XDG_CACHE_HOME/crankpress`` (an
    absolute one, as the XDG specification has it) or ``~/.cache/crankpress``, then ``designs`` in it."""
    root = os.environ.get(CACHE_ENV)
    if not root:
        xdg = os.environ.get("XDG_CACHE_HOME", "")
        root = (os.path.join(xdg, "crankpress") if os.path.isabs(xdg)
                else os.path.join(os.path.expanduser("~"), ".cache", "crankpress"))
    return Path(root) / "designs"


@functools.cache
def _computed_by() -> dict[str, str]:
    """What a design's bits depend on besides its parameters, part of an entry's key: the scipy
    and NumPy versions (scipy's from its metadata: not imported) and the CPU as numba's cache
    names it (its name and features: the BLAS/LAPACK kernels a solve runs are chosen per CPU),
    so that a cache folder shared by several machines holds an entry per kind of CPU."""
    import platform
    from importlib.metadata import version

    import llvmlite.binding as llvm  # loaded with numba by every stage that designs a filter

    features = llvm.get_host_cpu_features().flatten()
    return {"scipy": version("scipy"), "numpy": np.__version__, "machine": platform.machine(),
            "cpu": llvm.get_host_cpu_name(), "cpu_features": hashlib.sha256(features.encode()).hexdigest()[:16]}


def design(kind: str, params: Mapping[str, object], compute: Callable[[], Values],
           names: tuple[str, ...]) -> Values:
    """The design ``kind`` for ``params`` (JSON-able): read from the cache, or ``compute()``
    (which imports scipy) and stored.

    ``compute`` returns float64 arrays and ints by the ``names``; the result has the same names,
    the arrays read-only (an entry with other names is a miss).
    """
    key = {"format": _FORMAT, "kind": kind, "params": dict(params), **_computed_by()}
    text = json.dumps(key, sort_keys=True)
    path = cache_folder() / f"{kind}-{hashlib.sha256(text.encode()).hexdigest()[:20]}.json"
    values = _read(path, key)
    if values is None or sorted(values) != sorted(names):
        values = compute()
        _write(path, key, values)
    for value in values.values():
        if isinstance(value, np.ndarray):
            value.setflags(write=False)
    return values


def design_array(kind: str, params: Mapping[str, object], compute: Callable[[], np.ndarray]) -> np.ndarray:
    """:func:`design` of a design that is one float64 array (read-only)."""
    value = design(kind, params, lambda: {"array": compute()}, ("array",))["array"]
    if not isinstance(value, np.ndarray):
        raise TypeError(f"design cache entry {kind} holds {value!r}, not an array")
    return value


def _encode(value: np.ndarray | int) -> object:
    if isinstance(value, np.ndarray):
        flat = np.ascontiguousarray(value, dtype=np.float64).ravel()
        return {"shape": list(value.shape), "hex": [float(v).hex() for v in flat]}
    return int(value)


def _decode(value: object) -> np.ndarray | int:
    if isinstance(value, dict):
        flat = np.array([float.fromhex(v) for v in value["hex"]], dtype=np.float64)
        return flat.reshape(tuple(value["shape"]))
    if isinstance(value, int) and not isinstance(value, bool):
        return value
    raise ValueError(f"not a design value: {value!r}")


def _read(path: Path, key: dict) -> Values | None:
    """The entry at ``path`` if it holds ``key``; None when missing or unreadable (a miss)."""
    try:
        entry = json.loads(path.read_text(encoding="utf-8"))
        if entry["key"] != key:
            return None
        return {name: _decode(value) for name, value in entry["values"].items()}
    except (OSError, ValueError, KeyError, TypeError):
        return None


def _write(path: Path, key: dict, values: Values) -> None:
    """Store an entry atomically; a folder that cannot be written leaves the cache as it was."""
    from ..recording.output import atomic_output

    text = json.dumps({"key": key, "values": {name: _encode(v) for name, v in values.items()}}, indent=1)
    try:
        with atomic_output(path, overwrite=True, what="a filter design cache entry") as tmp:
            tmp.write_text(text, encoding="utf-8")
    except (OSError, ValueError):  # not writable, or not a regular file: a miss again next time
        pass
