"""crankpress.model: NARX virtual pressure sensor trained by RAGD (see docs/model.md)."""

from crankpress.model.baselines import AverageCycle, PhysicalInverse, TeacherForced
from crankpress.model.estimator import CyclePosition, Estimator
from crankpress.model.narx import (
                                   NarxConfig,
                                   NarxModel,
                                   NarxState,
                                   Scaling,
                                   init_model,
                                   initial_state,
                                   predict_closed_loop,
                                   predict_stream,
)
from crankpress.model.ragd import RagdConfig, RagdEstimator, TrainResult, train_ragd

__all__ = ["Estimator", "CyclePosition", "RagdEstimator", "TeacherForced", "PhysicalInverse", "AverageCycle",
           "NarxConfig", "NarxModel", "NarxState", "Scaling", "init_model", "initial_state",
           "predict_closed_loop", "predict_stream", "RagdConfig", "TrainResult", "train_ragd"]
