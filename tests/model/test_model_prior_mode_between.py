"""The prior alone (train's lagged inverse on the identified driveline) on a simulated engine whose
coupling mode lies between the firing frequencies of its two trained speeds: the trained points'
figures once the driveline filter carries through each recording's blocks (docs/model.md, *A
driveline mode between the trained speeds*)."""

from __future__ import annotations

import pytest

from crankpress.acquire.sim.config import SimConfig
from crankpress.model.estimator import EstimatorKind
from crankpress.model.workflow import TrainSettings, evaluate, train_recordings

#: The simulator's default engine (its encoder: tests/helpers calibration) with a 38 Hz coupling mode:
#: a three-cylinder fires at 25 and 50 Hz at the trained 1000 and 2000 rpm.
CFG = SimConfig().replace(coupling={"mode_hz": 38.0, "damping_ratio": 0.05}, adc={"sample_rate_hz": 20e3})
POINTS = ((1000, 10), (1000, 20), (2000, 10), (2000, 20))


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    from helpers.processing import recorded_points

    sets = recorded_points(tmp_path_factory.mktemp("mode_between"), CFG, POINTS, cycles=60, seed=90)
    settings = TrainSettings(prior=EstimatorKind.LAGGED_INVERSE, epochs=1, hidden=2, train_cycles=30, val_cycles=10,
                             gap=0, block_cycles=10)
    return train_recordings(sets, settings, names=[f"{rpm}/{nm}" for rpm, nm in POINTS])


@pytest.mark.slow
def test_the_prior_meets_the_trained_points_targets_across_the_mode(trained):
    """Measured, worst trained point Pmax / angle / net IMEP: 0.44 % / 0.20 deg / 1.49 %; with the history
    and the filter restarting at every interleaved block edge 0.70 % / 0.44 deg / 1.73 %."""
    assert trained.trained.provenance["driveline"]["used"]
    worst = {"pmax_err_pct": 0.0, "theta_err_deg": 0.0, "imep_err_pct": 0.0}
    for cs, part in zip(trained.sets, trained.parts, strict=True):
        s = evaluate(trained.trained, cs, part.test)[0][EstimatorKind.LAGGED_INVERSE]
        worst = {k: max(v, s[k]["mean_abs"]) for k, v in worst.items()}
    assert worst["pmax_err_pct"] <= 0.6 and worst["theta_err_deg"] <= 0.3 and worst["imep_err_pct"] <= 2.0
