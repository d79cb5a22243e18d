"""numba's start-up, without the import of ``scipy.linalg`` it does not need.

When numba builds its CPU target (the first kernel a process loads from the cache or compiles)
it imports ``numba.np.arraymath``, which probes for BLAS at import time by importing
``scipy.linalg.cython_blas``; that runs ``scipy.linalg``'s package and, through scipy's
array-API layer, ``numpy.f2py``: 0.13-0.2 s of every ``process`` run, for a flag that only picks
the BLAS dot over a loop in kernels that call ``np.dot`` (the processing chain calls no BLAS or
LAPACK; :func:`crankpress.process.misfire._solve_ridged` is written out for that). scipy is a
dependency, so BLAS is there: :func:`defer_blas_probe` imports ``numba.np.arraymath`` with the
probe passed, and puts numba's own check back for the kernels that do call BLAS, which still
run it when they are compiled or loaded. A stop signal waits until that import is done
(:func:`crankpress.stop_signals.stop_signals_held`).
"""

from __future__ import annotations

import sys

__all__ = ["defer_blas_probe"]


def defer_blas_probe() -> None:
    """Import ``numba.np.arraymath`` without its BLAS probe (scipy.linalg) and build numba's CPU
    target, as the first kernel would, with the stop signals held; nothing when it is
    already imported or numba's layout is not the one this was written for (numba 0.59-0.68:
    ``numba.np.linalg.ensure_blas``, read by ``arraymath`` at its import)."""
    if "numba.np.arraymath" in sys.modules:
        return
    from .stop_signals import stop_signals_held

    with stop_signals_held():  # a stop signal comes after numba's set-up, not inside it
        import numba.np.linalg as linalg

        probe = getattr(linalg, "ensure_blas", None)
        if probe is None:
            return
        linalg.ensure_blas = _scipy_is_a_dependency
        try:
            import numba.np.arraymath  # noqa: F401  # (imported here, without the probe)
        finally:
            linalg.ensure_blas = probe
        from numba.core.registry import cpu_target

        cpu_target.target_context.refresh()  # the rest of the first kernel's set-up (registries, runtime)


def _scipy_is_a_dependency() -> None:
    """The probe's stand-in: BLAS comes with scipy, which crankpress requires."""
