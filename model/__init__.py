"""crankpress.model: NARX virtual pressure sensor trained by RAGD (see docs/model.md)."""

from crankpress.model.io import load_model, save_model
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
from crankpress.model.ragd import RagdConfig, TrainResult, train_ragd

__all__ = ["NarxConfig", "NarxModel", "NarxState", "Scaling", "init_model", "initial_state",
           "predict_closed_loop", "predict_stream", "RagdConfig", "TrainResult", "train_ragd",
           "save_model", "load_model"]
