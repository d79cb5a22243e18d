"""numba started without its BLAS probe (core/numba_start.py): no ``scipy.linalg`` at start-up, and a
kernel that does call BLAS still gets it. Each case in a fresh interpreter."""

from __future__ import annotations

import json
import subprocess
import sys

_CASE = """
import json, sys
import numpy as np
from crankpress.numba_start import defer_blas_probe
import numba.np.linalg as linalg
probe = linalg.ensure_blas
defer_blas_probe()
import numba.np.arraymath as arraymath
after = sorted(m for m in sys.modules if m.startswith("scipy.linalg"))
restored = linalg.ensure_blas is probe
import numba

@numba.njit
def dot(a, b):
    return np.dot(a, b)

a, b = np.arange(1.0, 40.0), np.linspace(-1.0, 2.0, 39)
print(json.dumps({"after": after, "restored": restored, "have_blas": arraymath._HAVE_BLAS,
                  "dot": dot(a, b), "want": float(a @ b), "blas_then": "scipy.linalg" in sys.modules}))
"""


def test_no_scipy_linalg_at_start_and_blas_where_a_kernel_calls_it():
    out = subprocess.run([sys.executable, "-c", _CASE], capture_output=True, text=True, timeout=300, check=True)
    r = json.loads(out.stdout.splitlines()[-1])
    assert r["after"] == []  # numba's array maths imported, scipy.linalg not
    assert r["restored"] and r["have_blas"]
    assert abs(r["dot"] - r["want"]) <= 1e-12 * abs(r["want"])
    assert r["blas_then"]  # the np.dot kernel ran numba's own check, which imports it
