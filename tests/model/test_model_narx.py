"""Closed-loop kernel vs a plain-NumPy reference; streaming; model files."""

import json
import zipfile

import numpy as np
import pytest
from helpers.model_files import load_model, save_model

from crankpress.model.io import ModelFileError
from crankpress.model.kernels import CL_BLOCK
from crankpress.model.narx import (
    NarxConfig,
    NarxModel,
    Scaling,
    init_model,
    init_weights,
    initial_state,
    predict_closed_loop,
    predict_scaled,
    predict_stream,
)


def reference_closed_loop(W, V, us, d, l_out):
    """Plain NumPy NARX closed loop (method.md section 6), zero initial delay lines."""
    T, k = us.shape
    u_pad = np.vstack([np.zeros((d, k)), us])
    y_hist = np.zeros(l_out)
    out = np.empty(T)
    for t in range(T):
        taps = u_pad[t : t + d + 1][::-1]            # u(t), u(t-1) .. u(t-d)
        x = np.concatenate([[1.0], taps.T.ravel(), y_hist])
        h = 1.0 / (1.0 + np.exp(-(W @ x)))
        out[t] = V[0] + V[1:] @ h
        y_hist = np.concatenate([[out[t]], y_hist[:-1]])
    return out


def _model(n_inputs=2, seed=0):
    cfg = NarxConfig(n_inputs=n_inputs, input_delay=3, output_delay=4, n_hidden=5,
                     input_names=tuple(f"u{i}_rad_s2" for i in range(n_inputs)))
    rng = np.random.default_rng(seed)
    u = rng.standard_normal((6, 50, n_inputs)) * [3.0, 200.0][:n_inputs]
    d = 5 + rng.standard_normal((6, 50))
    return init_model(cfg, Scaling.fit(u, d), seed=seed, w_range=2.0, v_range=1.0), u


@pytest.mark.parametrize("n_inputs", [1, 2])
@pytest.mark.slow
def test_kernel_matches_numpy_reference(n_inputs):
    model, u = _model(n_inputs)
    p = predict_closed_loop(model, u)
    assert p.shape == u.shape[:2]
    us = model.scaling.scale_inputs(u)
    ref = model.scaling.unscale_target(
        reference_closed_loop(model.W, model.V, us, model.config.input_delay,
                              model.config.output_delay))
    np.testing.assert_allclose(p.ravel(), ref, rtol=1e-12, atol=1e-12)


def test_block_by_block_equals_whole_record_bit_for_bit():
    model, u = _model(2, seed=1)
    flat = u.reshape(-1, 2)
    whole = predict_closed_loop(model, flat)
    state, parts = initial_state(model), []
    cuts = [0, 1, 7, 8, 100, 173, flat.shape[0]]
    for a, b in zip(cuts[:-1], cuts[1:]):
        state, p = predict_stream(model, state, flat[a:b])
        parts.append(p)
    assert np.array_equal(np.concatenate(parts), whole)


def _random_network(n_inputs, d, l_out, m, seed):
    names = tuple(f"u{i}" for i in range(n_inputs))
    cfg = NarxConfig(n_inputs=n_inputs, input_delay=d, output_delay=l_out, n_hidden=m,
                     input_names=names)
    W, V = init_weights(cfg, seed, w_range=3.0, v_range=1.0)
    return cfg, W, V


@pytest.mark.parametrize("n_inputs,d,l_out,m,seed", [
    (2, 6, 6, 24, 0), (1, 0, 1, 1, 1), (3, 2, 5, 13, 2), (1, 9, 2, 8, 3), (2, 4, 9, 30, 4)])
@pytest.mark.slow
def test_scaled_closed_loop_matches_numpy_reference_on_random_networks(n_inputs, d, l_out, m,
                                                                      seed):
    """Random layouts (neurons not a multiple of 8, no input delay, one feedback tap) and
    large weights (saturated logistics), over several kernel blocks."""
    cfg, W, V = _random_network(n_inputs, d, l_out, m, seed)
    us = np.random.default_rng(seed + 10).standard_normal((3 * CL_BLOCK + 17, n_inputs)) * 3.0
    y, _ = predict_scaled(W, V, cfg, us)
    ref = reference_closed_loop(W, V, us, d, l_out)
    np.testing.assert_allclose(y, ref, rtol=1e-12, atol=1e-12 * np.abs(ref).max())


def test_nan_input_propagates_like_the_reference():
    cfg, W, V = _random_network(2, 6, 6, 24, 5)
    us = np.random.default_rng(5).standard_normal((300, 2))
    us[150, 1] = np.nan
    y, x = predict_scaled(W, V, cfg, us)
    ref = reference_closed_loop(W, V, us, 6, 6)
    assert np.array_equal(np.isnan(y), np.isnan(ref)) and np.isnan(y[150:]).all()
    np.testing.assert_allclose(y[:150], ref[:150], rtol=1e-12, atol=1e-12)
    assert np.isnan(x[cfg.feedback_index:]).all()


@pytest.mark.parametrize("block", [1, 5, CL_BLOCK - 1, CL_BLOCK + 1, "random"])
def test_stream_bit_exact_for_any_split(block):
    """Blocks of one sample, sizes that do not divide the kernel's block, random cuts."""
    cfg, W, V = _random_network(2, 6, 6, 24, 6)
    model = NarxModel(cfg, Scaling(np.zeros(2), np.ones(2), 0.0, 1.0), W, V)
    u = np.random.default_rng(6).standard_normal((5 * CL_BLOCK + 3, 2))
    whole = predict_closed_loop(model, u)
    if block == "random":
        cuts = np.unique(np.random.default_rng(7).integers(0, u.shape[0], 12))
    else:
        cuts = np.arange(block, u.shape[0], block)
    state, parts = initial_state(model), []
    for part in np.split(u, cuts):
        state, p = predict_stream(model, state, part)
        parts.append(p)
    assert np.array_equal(np.concatenate(parts), whole)
    _, x_whole = predict_scaled(W, V, cfg, u)
    assert np.array_equal(state.regressor, x_whole)


def test_stream_does_not_mutate_state():
    model, u = _model(1)
    s0 = initial_state(model)
    before = s0.regressor.copy()
    predict_stream(model, s0, u.reshape(-1, 1)[:20])
    assert np.array_equal(s0.regressor, before)


def test_io_round_trip_exact_and_no_pickle(tmp_path):
    model, u = _model(2, seed=2)
    model = model.with_weights(model.W, model.V, best_epoch=17)
    path = save_model(tmp_path / "m", model, provenance={"recording": "sim-0", "n": 3})
    loaded = load_model(path)
    assert np.array_equal(loaded.W, model.W) and np.array_equal(loaded.V, model.V)
    assert loaded.config == model.config
    assert loaded.scaling.to_dict() == model.scaling.to_dict()
    assert loaded.info["provenance"] == {"recording": "sim-0", "n": 3}
    assert np.array_equal(predict_closed_loop(loaded, u), predict_closed_loop(model, u))
    doc = json.loads(path.read_text())
    assert doc["best_epoch"] == 17 and doc["format"] == "crankpress.narx/1"
    with zipfile.ZipFile(tmp_path / "m.npz") as z:
        for name in z.namelist():
            assert b"pickle" not in z.read(name)[:200]
    with np.load(tmp_path / "m.npz", allow_pickle=False) as z:
        assert all(z[k].dtype == np.float64 for k in z.files)


def test_io_rejects_other_format(tmp_path):
    model, _ = _model(1)
    path = save_model(tmp_path / "m.json", model)
    doc = json.loads(path.read_text())
    doc["format"] = "something/else"
    path.write_text(json.dumps(doc))
    with pytest.raises(ModelFileError, match="format"):
        load_model(path)


def test_shape_errors_are_explicit():
    model, _ = _model(2)
    with pytest.raises(ValueError, match="inputs"):
        predict_closed_loop(model, np.zeros((10, 3)))
    with pytest.raises(ValueError, match="shape"):
        NarxModel(model.config, model.scaling, model.W[:, :-1], model.V)
