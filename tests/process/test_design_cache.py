"""The filter designs read back from the design cache are scipy's to the bit, for many parameter sets;
an entry of another scipy or CPU, a corrupt entry or a folder that cannot be written costs only a new design."""

from __future__ import annotations

import json

import numpy as np
import pytest
import scipy.signal

from crankpress.process import design_cache
from crankpress.process.order_filter import _filter_constants, _order_filter_sos, lookahead_for
from crankpress.process.pressure import _grid_fir


@pytest.fixture
def cache(tmp_path, monkeypatch):
    """An empty cache folder of its own, and the in-process caches of the designs cleared."""
    monkeypatch.setenv(design_cache.CACHE_ENV, str(tmp_path / "cache"))
    for cached in (_order_filter_sos, _filter_constants, _grid_fir):
        cached.cache_clear()
    yield tmp_path / "cache" / "designs"
    for cached in (_order_filter_sos, _filter_constants, _grid_fir):
        cached.cache_clear()


def same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    return a.shape == b.shape and a.tobytes() == b.tobytes()


def twice(cached, *args):
    """The design computed (a miss), then read back from the file (the in-process cache cleared)."""
    cached.cache_clear()
    first = cached(*args)
    cached.cache_clear()
    return first, cached(*args)


#: (samples per revolution, cut-off order, poles, stopband dB): grids of 0.1 to 10 deg, a 60-2 wheel's
#: 58 and 116, other orders, odd and even pole counts.
ORDER_FILTERS = [(360, 18.0, 8, 30.0), (720, 18.0, 8, 30.0), (3600, 18.0, 8, 30.0), (36 * 2 + 1, 18.0, 8, 30.0),
                 (58, 12.0, 8, 30.0), (116, 18.0, 6, 40.0), (120, 30.5, 5, 25.0), (90, 7.0, 3, 60.0),
                 (1440, 48.0, 10, 30.0)]


@pytest.mark.parametrize(("per_rev", "order", "poles", "stop_db"), ORDER_FILTERS)
def test_the_order_filter_and_its_constants_are_scipys_to_the_bit(cache, per_rev, order, poles, stop_db):
    wn = order / (per_rev / 2.0)
    sos_scipy = scipy.signal.cheby2(poles, stop_db, wn, output="sos")
    computed, read_back = twice(_order_filter_sos, per_rev, order, poles, stop_db)
    assert same_bits(computed, sos_scipy) and same_bits(read_back, sos_scipy)
    assert len(list(cache.glob("order_filter_sos-*.json"))) == 1

    sos = np.ascontiguousarray(sos_scipy)
    for tol in (1e-9, 1e-6):
        (zi_a, look_a), (zi_b, look_b) = twice(_filter_constants, sos.tobytes(), sos.shape, tol)
        zi_scipy = scipy.signal.sosfilt_zi(sos)
        assert same_bits(zi_a, zi_scipy) and same_bits(zi_b, zi_scipy)
        assert look_a == look_b == lookahead_for(sos, tol)
        assert not zi_b.flags.writeable


@pytest.mark.parametrize(("ratio", "half_width", "grid_cutoff", "beta"),
                         [(10, 4, 0.8, 6.0), (5, 4, 0.8, 6.0), (2, 8, 0.5, 8.6), (20, 3, 0.95, 4.0), (4, 6, 1.0, 0.0)])
def test_the_grid_fir_is_scipys_to_the_bit(cache, ratio, half_width, grid_cutoff, beta):
    n = 2 * half_width * ratio + 1
    h = scipy.signal.firwin(n, grid_cutoff / ratio, window=("kaiser", beta))
    computed, read_back = twice(_grid_fir, ratio, half_width, grid_cutoff, beta)
    assert same_bits(computed, h / h.sum()) and same_bits(read_back, h / h.sum())
    assert len(list(cache.glob("grid_fir-*.json"))) == 1


def test_an_entry_is_read_back_not_recomputed_and_keyed_by_its_parameters(cache):
    calls = []

    def compute():
        calls.append(1)
        return {"h": np.array([0.1, 1.0 / 3.0]), "n": 7}

    first = design_cache.design("test", {"a": 1.5}, compute, ("h", "n"))
    again = design_cache.design("test", {"a": 1.5}, compute, ("h", "n"))
    assert calls == [1] and again["n"] == 7 and same_bits(again["h"], first["h"])
    design_cache.design("test", {"a": 2.5}, compute, ("h", "n"))
    assert calls == [1, 1]
    assert design_cache.design("test", {"a": 1.5}, lambda: {"g": 3}, ("g",)) == {"g": 3}  # other names: a miss


def test_an_entry_of_another_scipy_or_cpu_or_a_corrupt_one_is_designed_again(cache, monkeypatch):
    calls = []

    def compute():
        calls.append(1)
        return np.array([0.25])

    design_cache.design_array("test", {"a": 1}, compute)
    (entry,) = cache.glob("test-*.json")
    here = design_cache._computed_by()
    for other in ({"scipy": "0.1.0"}, {"cpu": "another-cpu"}):
        monkeypatch.setattr(design_cache, "_computed_by", lambda other=other: {**here, **other})
        design_cache.design_array("test", {"a": 1}, compute)
    assert calls == [1, 1, 1]
    monkeypatch.setattr(design_cache, "_computed_by", lambda: here)

    entry.write_text("{not json", encoding="utf-8")
    assert design_cache.design_array("test", {"a": 1}, compute)[0] == 0.25
    assert calls == [1, 1, 1, 1]
    assert json.loads(entry.read_text(encoding="utf-8"))["values"]["array"]["hex"] == [(0.25).hex()]  # written anew


def test_a_cache_folder_that_cannot_be_made_only_costs_the_design(tmp_path, monkeypatch):
    blocker = tmp_path / "a_file"
    blocker.write_text("", encoding="utf-8")
    monkeypatch.setenv(design_cache.CACHE_ENV, str(blocker))
    calls = []
    for _ in range(2):
        value = design_cache.design_array("test", {"a": 1}, lambda: calls.append(1) or np.array([2.0]))
    assert calls == [1, 1] and value[0] == 2.0


def test_the_cache_folder_follows_the_environment(monkeypatch, tmp_path):
    monkeypatch.delenv(design_cache.CACHE_ENV, raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert design_cache.cache_folder() == tmp_path / "xdg" / "crankpress" / "designs"
    monkeypatch.setenv("XDG_CACHE_HOME", "relative/cache")  # ignored (XDG: absolute paths only)
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert design_cache.cache_folder() == tmp_path / "home" / ".cache" / "crankpress" / "designs"
    monkeypatch.setenv(design_cache.CACHE_ENV, str(tmp_path / "own"))
    assert design_cache.cache_folder() == tmp_path / "own" / "designs"

