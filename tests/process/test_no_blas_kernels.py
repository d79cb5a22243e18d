"""The chain's two kernels that used numba's BLAS/LAPACK (``np.linalg.solve``, ``np.dot``), written
out so that processing never imports ``scipy.linalg`` (core/numba_start.py), against NumPy's LAPACK."""

from __future__ import annotations

import numpy as np
import pytest

from crankpress.process.metrics import _orthonormal_powers
from crankpress.process.misfire import _solve, _solve_ridged


@pytest.mark.parametrize("p", [2, 5, 9])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_ridged_solve_equals_lapacks(p, seed):
    """Normal equations of a least-squares fit (the misfire predictor's), well and badly conditioned."""
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(40, p)) * np.logspace(0, 4, p)  # columns over four decades
    gram, moment = x.T @ x, x.T @ rng.normal(size=40)
    want = _solve(gram, moment)  # NumPy's LAPACK, the same ridge
    got = _solve_ridged(gram, moment)
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=0)
    ridge = 1e-9 * (np.trace(gram) / p + 1e-30)
    np.testing.assert_allclose((gram + ridge * np.eye(p)) @ got, moment, rtol=1e-10, atol=1e-10 * np.abs(moment).max())


def test_the_ridged_solve_pivots():
    """A zero first pivot (a permutation): elimination without row exchanges would divide by the ridge."""
    gram = np.array([[0.0, 2.0, 0.0], [2.0, 0.0, 1.0], [0.0, 1.0, 3.0]])
    moment = np.array([1.0, -2.0, 0.5])
    np.testing.assert_allclose(_solve_ridged(gram, moment), _solve(gram, moment), rtol=1e-12)


@pytest.mark.parametrize(("length", "degree"), [(7, 2), (21, 3), (61, 4)])
def test_the_orthonormal_powers_span_the_polynomials(length, degree):
    """Rows orthonormal, and the same basis as the QR factorisation of the Vandermonde matrix (up to sign)."""
    q = _orthonormal_powers(length, degree)
    np.testing.assert_allclose(q @ q.T, np.eye(degree + 1), atol=1e-13)
    half = 0.5 * (length - 1)
    x = (np.arange(length) - half) / half
    qr = np.linalg.qr(np.vander(x, degree + 1, increasing=True))[0].T
    np.testing.assert_allclose(q, qr * np.sign(np.sum(qr * q, axis=1))[:, None], atol=1e-12)
