"""Log the model's training curves and reconstructions from plain numpy arrays.

The front door calls these with the trainer's and the model's own arrays; nothing here
knows about the model. A finished run is logged whole with :func:`log_training`, a
reconstruction with :func:`log_reconstruction`.
"""

from __future__ import annotations

import numpy as np
import rerun as rr
from numpy.typing import ArrayLike

from .. import conventions
from . import paths as P
from .log_blocks import Styler, send_scalars, whole_degrees

#: Angle of one engine cycle, deg (``conventions.CYCLE_DEG``): cycle k's samples go to crank_angle 720 k + theta.
CYCLE_DEG = int(conventions.CYCLE_DEG)


def _vector(name: str, x: ArrayLike, n: int | None = None) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if a.ndim != 1 or (n is not None and a.shape[0] != n):
        want = f"({n},)" if n is not None else "(n,)"
        raise ValueError(f"{name} must have shape {want}, got {a.shape}")
    return a


def log_training(rec: rr.RecordingStream, epochs: ArrayLike, train_err: ArrayLike, val_err: ArrayLike,
                 best_epoch: int, *,
                 metric: str = "mse") -> None:
    """Training curves on the ``epoch`` timeline, with the chosen epoch marked.

    Parameters
    ----------
    rec : rerun.RecordingStream
    epochs : array_like of int, shape (n,)
        Epoch numbers.
    train_err, val_err : array_like of float, shape (n,)
        Training and validation error per epoch (unit as the metric says; ``mse`` in bar²).
    best_epoch : int
        The epoch whose weights were kept; must be one of ``epochs``.
    metric : str
        Name of the error, part of the paths ``/training/train_<metric>``, ``/training/val_<metric>``.

    Logs ``/training/train_<metric>``, ``/training/val_<metric>`` (lines) and
    ``/training/best_epoch`` (one point: the validation error at the best epoch).
    """
    ep = np.asarray(epochs)
    if ep.ndim != 1 or not np.issubdtype(ep.dtype, np.integer):
        raise ValueError(f"epochs must be a 1-d integer array, got shape {ep.shape} dtype {ep.dtype}")
    train = _vector("train_err", train_err, ep.shape[0])
    val = _vector("val_err", val_err, ep.shape[0])
    hit = np.flatnonzero(ep == best_epoch)
    if hit.size == 0:
        raise ValueError(f"best_epoch {best_epoch} is not one of the epochs {ep.min()}..{ep.max()}")
    style = Styler(rec)
    for split, values in (("train", train), ("val", val)):
        path = P.training_curve(split, metric)
        style(path)
        send_scalars(rec, path, values, epoch=ep)
    style(P.TRAINING_BEST)
    send_scalars(rec, P.TRAINING_BEST, val[hit[:1]], epoch=ep[hit[:1]])


def log_reconstruction(rec: rr.RecordingStream, theta_deg: ArrayLike, target_bar: ArrayLike, predicted_bar: ArrayLike,
                       pmax_err_pct: ArrayLike, angle_err_deg: ArrayLike, *, cycles: ArrayLike | None = None) -> None:
    """Target against reconstructed pressure per cycle, and every cycle's errors.

    Parameters
    ----------
    rec : rerun.RecordingStream
    theta_deg : array_like, shape (n,)
        Crank angle of each sample within its cycle, deg (convention frame, e.g. -360..359).
    target_bar, predicted_bar : array_like, shape (n_cycles, n)
        Measured (target) and reconstructed pressure, bar.
    pmax_err_pct : array_like, shape (n_cycles,)
        Error of the reconstructed Pmax per cycle, % of the target's.
    angle_err_deg : array_like, shape (n_cycles,)
        Error of the angle of Pmax per cycle, deg.
    cycles : array_like of int, shape (n_cycles,), optional
        Engine cycle numbers (default ``0 .. n_cycles - 1``); with the recording's own
        numbers the traces line up with ``/pressure/...`` on ``crank_angle``.

    Logs ``/model/target_bar`` and ``/model/predicted_bar`` on ``crank_angle``
    (``720 cycle + theta``, whole degrees: samples between whole degrees are left out) and
    ``cycle``; ``/model/error/pmax_pct`` and ``/model/error/theta_pmax_deg`` on ``cycle``
    and ``crank_angle`` (``720 cycle``).
    """
    theta = _vector("theta_deg", theta_deg)
    target = np.asarray(target_bar, dtype=np.float64)
    predicted = np.asarray(predicted_bar, dtype=np.float64)
    if target.ndim != 2 or target.shape[1] != theta.shape[0]:
        raise ValueError(f"target_bar must have shape (n_cycles, {theta.shape[0]}), got {target.shape}")
    if predicted.shape != target.shape:
        raise ValueError(f"predicted_bar must have shape {target.shape}, got {predicted.shape}")
    n_cycles = target.shape[0]
    pmax = _vector("pmax_err_pct", pmax_err_pct, n_cycles)
    angle_err = _vector("angle_err_deg", angle_err_deg, n_cycles)
    cyc = np.arange(n_cycles, dtype=np.int64) if cycles is None else np.asarray(cycles, dtype=np.int64)
    if cyc.shape != (n_cycles,):
        raise ValueError(f"cycles must have shape ({n_cycles},), got {cyc.shape}")
    local, keep = whole_degrees(theta)
    if keep is not None:
        target, predicted = target[:, keep], predicted[:, keep]
    angle = (cyc[:, None] * CYCLE_DEG + local[None, :]).ravel()
    cycle_col = np.repeat(cyc, local.shape[0])
    style = Styler(rec)
    for path, values in ((P.MODEL_TARGET, target), (P.MODEL_PREDICTED, predicted)):
        style(path)
        send_scalars(rec, path, values.ravel(), crank_angle=angle, cycle=cycle_col)
    for path, values in ((P.MODEL_ERROR_PMAX, pmax), (P.MODEL_ERROR_ANGLE, angle_err)):
        style(path)
        send_scalars(rec, path, values, crank_angle=cyc * CYCLE_DEG, cycle=cyc)
