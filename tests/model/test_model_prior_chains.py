"""The prior's history and driveline filter run on through each recording's consecutive cycles
when its training cycles come in interleaved blocks (model.multi.consecutive_runs)."""

from __future__ import annotations

import numpy as np
import pytest
from helpers.driveline import MODE, SPC
from helpers.driveline import kinematic_record as _record

from crankpress.model.baselines import LaggedInverse
from crankpress.model.multi import consecutive_runs, interleaved_blocks


def test_runs_join_a_recordings_blocks_and_its_validation_cycles():
    cycles = np.concatenate([np.arange(12), np.r_[0:5, 6:12]])  # the second recording dropped cycle 5
    train = interleaved_blocks([np.arange(8), 12 + np.arange(8)], 3)
    index = np.concatenate([train, np.arange(8, 10), 12 + np.arange(8, 10)])
    runs = [index[r].tolist() for r in consecutive_runs(cycles, index)]
    assert runs == [list(range(10)), [12, 13, 14, 15, 16], list(range(17, 22))]


@pytest.mark.parametrize("mode", [MODE, {}])
def test_the_filter_carried_across_blocks_is_filtering_the_run_at_once(mode):
    rng = np.random.default_rng(4)
    runs = [_record(9, rng, 105.0), _record(9, rng, 210.0)]
    cycles = np.concatenate([np.arange(9), np.arange(9)])
    index = interleaved_blocks([np.arange(9), 9 + np.arange(9)], 2)  # blocks of 2 cycles, points taking turns
    u = np.concatenate(runs)[index]
    est = LaggedInverse(omega_index=1, alpha_index=0, **mode)
    est.samples_per_cycle = SPC
    v = est._chained_variables(u, consecutive_runs(cycles, index)).reshape(len(index), SPC, -1)
    whole = np.concatenate([est._record_variables(r).reshape(9, SPC, -1) for r in runs])
    assert np.array_equal(v, whole[index])  # bit for bit
    # without the chains each block edge restarts the history (and the filter): other numbers
    assert not np.array_equal(est._record_variables(u).reshape(len(index), SPC, -1), whole[index])


def test_chains_must_hold_every_cycle_once():
    est = LaggedInverse(omega_index=1, alpha_index=0)
    u = _record(3, np.random.default_rng(1), 105.0)
    with pytest.raises(ValueError, match="each of the 3 cycles once"):
        est._chained_variables(u, [np.array([0, 1])])
    with pytest.raises(ValueError, match="validation cycles"):
        est.fit(u, u[..., 0], chains=[np.arange(3)])


def test_fit_on_chains_is_the_fit_on_the_runs_in_order():
    rng = np.random.default_rng(8)
    runs = [_record(6, rng, 105.0), _record(6, rng, 210.0)]
    d_runs = [np.cumsum(r[..., 0], axis=1) * 1e-3 + 0.01 * r[..., 1] for r in runs]
    cycles = np.concatenate([np.arange(6), np.arange(6)])
    train = interleaved_blocks([np.arange(4), 6 + np.arange(4)], 2)
    val = np.r_[4, 5, 10, 11]
    u, d = np.concatenate(runs), np.concatenate(d_runs)
    chains = consecutive_runs(cycles, np.concatenate([train, val]))
    a = LaggedInverse(omega_index=1, alpha_index=0, clip=100.0, **MODE).fit(u[train], d[train], u[val], d[val],
                                                                             chains=chains)
    order = np.r_[0:4, 6:10]  # the same training cycles, each run's in recording order
    b = LaggedInverse(omega_index=1, alpha_index=0, clip=100.0, **MODE).fit(
        u[order], d[order], u[val], d[val], chains=consecutive_runs(cycles, np.concatenate([order, val])))
    assert np.allclose(a.coef, b.coef, rtol=1e-6, atol=1e-9 * np.abs(b.coef).max())
    both = np.concatenate([train, val])
    p = a.predict_chained(u[both], chains)
    assert np.array_equal(p[np.argsort(both)][:6], a.predict(runs[0]))  # each run as one record
