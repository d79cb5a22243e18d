"""The model's defaults and spellings that the parsers of train, evaluate, predict, view and demo show.

Importing :mod:`crankpress.model` loads numba and compiles nothing but still costs half a
second, which every ``--help`` would wait for; so the parsers take these literals, and
tests/cli/test_cli_defaults.py checks each one against the module that owns it (a default
changed there and not here fails that test).
"""

from __future__ import annotations

#: ``NarxConfig`` (model/narx.py): hidden neurons, input delays d, fed-back output delays l.
HIDDEN = 24
INPUT_DELAY = 6
OUTPUT_DELAY = 6

#: ``RagdConfig`` (model/ragd.py): epochs, block schedule, cycles per block, mu (of V and W), seed.
EPOCHS = 1000
SCHEDULE = "rotate"
BLOCK_CYCLES = 10
MU = 10.0
SEED = 0

#: ``Split.sequential``'s (n_train, n_val, gap) (model/workflow.py ``DEFAULT_SPLIT``), cycles.
SPLIT_CYCLES = (100, 40, 10)

#: ``DRIVELINE_CHOICES`` and ``TrainSettings.driveline`` (model/workflow.py).
DRIVELINE_CHOICES = ("identify", "none", "nonlinear")
DRIVELINE = "identify"

#: ``--prior``: ``AUTO_PRIOR`` and the spelling of every prior of ``PRIORS`` (model/workflow.py).
PRIOR_CHOICES = ("auto", "none", "lagged")

#: ``EstimatorKind.cli`` of every estimator, in the enum's order (model/estimator.py).
METHOD_SPELLINGS = ("ragd", "teacher_forced", "physical_inverse", "average_cycle", "inverse_model", "lagged",
                    "ragd_alone")

#: ``MAX_BAND_PCT`` (model/uncertainty.py): the widest 2-sigma band of Pmax predict accepts quietly, % of Pmax.
MAX_BAND_PCT = 5.0
