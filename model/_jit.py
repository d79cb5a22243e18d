"""Numba flags of the model stage, in one place.

Every kernel of :mod:`crankpress.model` is compiled with :data:`JIT_OPTIONS`. The
fast-math subset allows re-association and contraction (so LLVM may vectorise the
dot products with FMA) but keeps NaN/Inf semantics, so the finiteness checks of the
trainer still work. The results are deterministic for a given machine: the same
code path runs for every sample, whether a record is processed whole or in blocks.
"""

from __future__ import annotations

import numba

__all__ = ["JIT_OPTIONS", "njit"]

#: Options shared by every ``@njit`` kernel of the model stage.
JIT_OPTIONS = {
    "cache": True,
    "nogil": True,
    "fastmath": {"reassoc", "contract", "nsz", "arcp"},
}


def njit(func):
    """``numba.njit`` with :data:`JIT_OPTIONS` (``cache=True``)."""
    return numba.njit(**JIT_OPTIONS)(func)
