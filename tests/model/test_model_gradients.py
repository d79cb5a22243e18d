"""RTRL total derivatives of the closed-loop output vs central finite differences."""

import numpy as np
import pytest

from crankpress.model.narx import NarxConfig, init_weights, predict_scaled
from crankpress.model.ragd import closed_loop_derivatives


def _small(n_inputs, seed):
    names = tuple(f"u{i}" for i in range(n_inputs))
    cfg = NarxConfig(n_inputs=n_inputs, input_delay=2, output_delay=2, n_hidden=3,
                     input_names=names)
    W, V = init_weights(cfg, seed, w_range=2.0, v_range=1.0)
    us = np.random.default_rng(seed + 100).standard_normal((30, n_inputs))
    return cfg, W, V, us


@pytest.mark.parametrize("n_inputs,seed", [(1, 0), (1, 1), (2, 2)])
@pytest.mark.slow
def test_rtrl_matches_central_differences(n_inputs, seed):
    cfg, W, V, us = _small(n_inputs, seed)
    y, dV, dW = closed_loop_derivatives(W, V, cfg, us)
    y_ref, _ = predict_scaled(W, V, cfg, us)
    np.testing.assert_allclose(y, y_ref, rtol=1e-13, atol=1e-13)
    h = 1e-6
    num_V = np.empty_like(dV)
    for i in range(V.size):
        vp, vm = V.copy(), V.copy()
        vp[i] += h
        vm[i] -= h
        num_V[:, i] = (predict_scaled(W, vp, cfg, us)[0] - predict_scaled(W, vm, cfg, us)[0]) / (2 * h)
    num_W = np.empty_like(dW)
    for j in range(W.shape[0]):
        for q in range(W.shape[1]):
            wp, wm = W.copy(), W.copy()
            wp[j, q] += h
            wm[j, q] -= h
            num_W[:, j, q] = (predict_scaled(wp, V, cfg, us)[0]
                              - predict_scaled(wm, V, cfg, us)[0]) / (2 * h)
    # relative to the largest derivative of the same step (entries can be ~0)
    scale_V = np.maximum(np.abs(num_V).max(axis=1, keepdims=True), 1e-3)
    scale_W = np.maximum(np.abs(num_W).reshape(30, -1).max(axis=1), 1e-3)[:, None, None]
    assert np.max(np.abs(dV - num_V) / scale_V) < 1e-5
    assert np.max(np.abs(dW - num_W) / scale_W) < 1e-5



def test_feedback_path_is_not_negligible():
    cfg, W, V, us = _small(1, 3)
    _, dV, _ = closed_loop_derivatives(W, V, cfg, us)
    # at step t the direct part of dy/dV[0] is exactly 1; the total differs when fed back
    assert np.abs(dV[3:, 0] - 1.0).max() > 1e-3
