"""The settings of ``crankpress study`` (:class:`StudySettings`), apart from the study itself
(:mod:`crankpress.cli.study`, which imports the model): ``crankpress study --help`` shows
their defaults without loading numba."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

__all__ = ["StudySettings"]


@dataclass(frozen=True)
class StudySettings:
    """Everything that defines a study run (all of it is written into the report)."""

    work_dir: str = "recordings/study"
    output: str = "docs/results.md"
    cycles: int = 400                 # cycles per recorded test point
    epochs: int = 1000
    hidden: int = 24
    input_delay: int = 6
    output_delay: int = 6
    mu: float = 10.0
    alpha_rate: float = 0.9
    train_cycles: int = 100           # single-point training set (blocks of block_cycles, rotated)
    block_cycles: int = 10
    schedule: str = "rotate"
    val_cycles: int = 40
    test_from: int = 150              # first test cycle at the training point
    seeds: tuple = (0, 1, 2, 3, 4, 5)  # seed-to-seed spread of the key rows (simulator and weights)
    train_point: tuple[float, float] = (1000.0, 10.0)
    test_points: tuple = ((1000.0, 10.0), (1000.0, 20.0), (1500.0, 10.0))
    grid_points: tuple = ((1000.0, 10.0), (1000.0, 20.0), (2000.0, 10.0), (2000.0, 20.0))
    grid_test_points: tuple = ((1500.0, 15.0), (1500.0, 10.0))
    grid_train_per_point: int = 30    # cycles per grid point in the multi-condition training set
    grid_val_per_point: int = 10
    grid_seeds: tuple = (0, 1, 2)     # weight seeds of the multi-condition model (recordings: simulator seed 0)
    grid_velocity_scale: str = "mean"  # "mean": (omega - mean) / mean (per unit); "std": unit std like the others
    grid_prior: str = "lagged"        # what the multi-condition RAGD learns on (model.workflow.parse_prior)
    engines: tuple = ()               # simulated engines of the multi-condition model (SIM_ENGINES keys; () = all)
    jobs: int = 2                     # worker processes (each single-threaded)
    quick: bool = False

    def __post_init__(self) -> None:
        if not self.engines:  # every study engine this simulator can build
            from .study import available_engines

            object.__setattr__(self, "engines", available_engines())

    @classmethod
    def quick_settings(cls, **kw: Any) -> StudySettings:
        """Tiny settings for a smoke test (seconds, numbers meaningless)."""
        base: dict[str, Any] = dict(cycles=40, epochs=3, train_cycles=10, block_cycles=5, val_cycles=5, test_from=15,
                    grid_train_per_point=5, grid_val_per_point=3, grid_seeds=(0, 1), hidden=4, quick=True)
        base.update(kw)
        return cls(**base)
