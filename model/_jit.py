"""Numba flags of the model stage, in one place.

Every kernel of :mod:`crankpress.model` is compiled with :data:`JIT_OPTIONS`. No
fast-math: with re-association and contraction allowed, LLVM sums the dot products in an
order that depends on the CPU's vector width (AVX2 or AVX-512) and fuses them into FMAs
where it likes, so the same training run gave different weights on two machines, and
RAGD's chaotic closed loop turned the last-bit differences into a different best epoch
(docs/model.md, *Reproducibility*). Strict IEEE order costs the RAGD step ~40 % here
(1.7 against 1.25 us/sample, ``bench/bench_model.py``), inside its 2 us target.
``error_model="numpy"``: a float division by zero gives inf/nan instead of raising, so
numba emits no zero-divisor branch. The same code path
runs for every sample, whether a record is processed whole or in blocks.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numba

__all__ = ["JIT_OPTIONS", "njit", "njit_inline"]

#: Options shared by every ``@njit`` kernel of the model stage.
JIT_OPTIONS = {
    "cache": True,
    "nogil": True,
    "fastmath": False,
    "error_model": "numpy",
}


def njit(func: Callable[..., Any]) -> Any:
    """``numba.njit`` with :data:`JIT_OPTIONS` (``cache=True``); a numba dispatcher (untyped: numba is
    not followed by mypy)."""
    return numba.njit(**JIT_OPTIONS)(func)


def njit_inline(func: Callable[..., Any]) -> Any:
    """:func:`njit` inlined into its callers at the numba IR level (``inline="always"``).

    For the small helpers called in the per-sample loops: numba compiles every function
    into its own module, so LLVM cannot inline across them; an un-inlined call costs an
    argument marshalling of every array and stops the caller's loops from vectorising.
    """
    return numba.njit(inline="always", **JIT_OPTIONS)(func)
