"""Train, evaluate and predict on processed recordings: RAGD beside its baselines.

Glue between :class:`crankpress.process.dataset.CycleSet` (angle-domain arrays per cycle)
and the model stage. A trained :class:`Bundle` maps method names to estimators
(:class:`crankpress.model.estimator.Estimator`); training, scoring and prediction loop
over them. Its files (:func:`save_bundle`, :func:`load_bundle`; layout in
:mod:`crankpress.model.io`) are plain data with one stem:

* ``STEM.json`` + ``STEM.npz``: the RAGD model (best epoch), provenance, chosen epoch;
* ``STEM.teacher_forced.json`` + ``.npz``: the teacher-forced baseline network;
* ``STEM.baselines.json``: the physical inverse's fitted constants, the average cycle and
  (under ``estimators``) the inverse model;
* ``STEM.curves.json``: per-epoch training curves of both trainers.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from .baselines import AverageCycle, InverseModel, LaggedInverse, PhysicalInverse, TeacherForced
from .evaluate import cycle_errors, summarise
from .io import load_bundle_files, save_bundle_files
from .narx import NarxConfig, Scaling
from .ragd import RagdConfig, RagdEstimator

#: Input name (CLI) -> (CycleSet attribute or method, name with unit stored in the model).
INPUTS = {
    "alpha": ("alpha_rad_s2", "alpha_rad_s2"),
    "omega": ("omega_rad_s", "omega_rad_s"),
    "alpha_synth": ("synthesised_alpha_rad_s2", "alpha_synth_rad_s2"),
    "phase_sin": ("firing_phase_sin", "firing_phase_sin"),
    "phase_cos": ("firing_phase_cos", "firing_phase_cos"),
}
METHODS = ("RAGD", "teacher forced", "physical inverse", "average cycle", "inverse model", "lagged inverse")
#: Priors RAGD can learn on (``train --prior``): name -> what it is.
PRIORS = {"none": "the network alone (the paper's model)",
          "lagged": "a linear inverse with lagged accelerations (LaggedInverse); the network learns its residual"}


def input_arrays(cs, names) -> np.ndarray:
    """Exogenous inputs (n_cycles, samples, n_inputs) of a CycleSet by short names."""
    cols = []
    for name in names:
        if name not in INPUTS:
            raise ValueError(f"unknown input {name!r}; choose from {', '.join(INPUTS)}")
        attr = getattr(cs, INPUTS[name][0])
        cols.append(attr() if callable(attr) else attr)
    return np.stack(cols, axis=-1)


def cycle_theta0_deg(cs) -> float:
    """Angle of sample 0 of each cycle relative to its cycle (e.g. -120 deg)."""
    a = float(cs.theta_deg[0, 0])
    if len(cs.cycles):  # the window of engine cycle k starts 720 k after that of cycle 0
        return a - 720.0 * float(cs.cycles[0])
    return a - 720.0 * round((a + 360.0) / 720.0 - 0.5)


@dataclass(frozen=True)
class Split:
    """Which cycles (indices into the CycleSet) train, validate and test."""

    train: np.ndarray
    val: np.ndarray
    test: np.ndarray

    @classmethod
    def sequential(cls, n: int, n_train: int = 100, n_val: int = 40, gap: int = 10) -> Split:
        """First ``n_train`` cycles train, the next ``n_val`` validate, the rest (after
        ``gap``) are the unseen test cycles."""
        if n_train + n_val + gap >= n:
            raise ValueError(f"{n} cycles cannot hold {n_train} training + {n_val} validation cycles "
                             "and leave any to test; record more cycles")
        idx = np.arange(n)
        return cls(idx[:n_train], idx[n_train:n_train + n_val], idx[n_train + n_val + gap:])


@dataclass
class Bundle:
    """Trained estimators of one training run.

    Attributes
    ----------
    estimators : dict
        Method name (as printed in the tables, :data:`METHODS`) -> estimator, in table
        order; ``"RAGD"`` is the model itself, the others are baselines.
    inputs : tuple of str
        Input short names (keys of :data:`INPUTS`).
    curves : dict
        Per-epoch curves of each epoch-wise trainer (method name -> curves) and its chosen
        epoch (``"<kind>_best_epoch"``, e.g. ``ragd_best_epoch``).
    provenance : dict
        Plain data: recording, split, inputs.
    """

    estimators: dict
    inputs: tuple
    curves: dict = field(default_factory=dict)
    provenance: dict = field(default_factory=dict)

    @property
    def model(self):
        """The RAGD network (:class:`crankpress.model.narx.NarxModel`)."""
        return self.estimators["RAGD"].model


def _kinematic_columns(inputs) -> dict:
    """``omega_index`` / ``alpha_index`` of an inverse model on ``inputs`` (None when absent)."""
    omega = [i for i, n in enumerate(inputs) if n == "omega"]
    alpha = [i for i, n in enumerate(inputs) if n.startswith("alpha")]
    return {"omega_index": omega[0] if omega else None, "alpha_index": alpha[0] if alpha else None}


def make_prior(name: str, inputs, step_deg: float):
    """The untrained prior ``name`` (a key of :data:`PRIORS`) on ``inputs``; None for "none"."""
    if name not in PRIORS:
        raise ValueError(f"unknown prior {name!r}; choose from {', '.join(PRIORS)}")
    if name == "none":
        return None
    cols = _kinematic_columns(inputs)
    if cols["omega_index"] is None and cols["alpha_index"] is None:
        raise ValueError(f"the {name} prior needs omega or alpha among the inputs, got {', '.join(inputs)}")
    return LaggedInverse(**cols, step_deg=step_deg)


def default_estimators(inputs, *, narx: NarxConfig, ragd: RagdConfig, theta0_deg: float, step_deg: float,
                       baselines: bool = True, scaling: Scaling | None = None, geometry=None,
                       prior: str = "none") -> dict:
    """RAGD and the baselines that apply to ``inputs``, untrained, in table order.

    RAGD on the prior ``prior`` (:data:`PRIORS`). Teacher forcing (same network and
    settings as RAGD, no prior) and, when an acceleration is among the inputs, the physical
    inverse on it, unless ``baselines`` is false; the average cycle always (it costs
    nothing); then the inverse model (Dunne & Bennett style) and the lagged inverse (alone,
    so that tables show what the network adds to it) on the speed and acceleration among
    the inputs, unless ``baselines`` is false.
    """
    est = {"RAGD": RagdEstimator(narx, ragd, scaling, prior=make_prior(prior, inputs, step_deg))}
    if baselines:
        est["teacher forced"] = TeacherForced(narx, ragd, scaling)
        alpha = [i for i, n in enumerate(inputs) if n.startswith("alpha")]
        if alpha:
            est["physical inverse"] = PhysicalInverse(geometry=geometry, input_index=alpha[0],
                                                      theta0_deg=theta0_deg, step_deg=step_deg)
    est["average cycle"] = AverageCycle()
    if baselines:
        est["inverse model"] = InverseModel(**_kinematic_columns(inputs), step_deg=step_deg)
        est["lagged inverse"] = LaggedInverse(**_kinematic_columns(inputs), step_deg=step_deg)
    return est


def train_bundle(cs, inputs=("alpha", "omega"), split: Split | None = None, *, narx: NarxConfig | None = None,
                 ragd: RagdConfig | None = None, baselines: bool = True, progress=None, provenance=None,
                 scaling: Scaling | None = None, estimators: dict | None = None, prior: str = "none") -> Bundle:
    """Train RAGD (and the baselines) on the cycles of ``split`` of a CycleSet.

    ``scaling``: the networks' input/target scaling (default: zero mean, unit std of each
    input and of the target over the training cycles); the same for RAGD and teacher forced.
    ``estimators``: name -> untrained estimator, to train instead of
    :func:`default_estimators` (which ``narx``, ``ragd``, ``baselines`` and ``scaling``
    configure, with RAGD on ``prior``, a key of :data:`PRIORS`).
    ``progress(method, epoch, train_rmse_bar, val_rmse_bar)``.
    """
    split = split or Split.sequential(len(cs))
    u = input_arrays(cs, inputs)
    d = cs.merged_bar
    theta0 = cycle_theta0_deg(cs)
    if estimators is None:
        names = tuple(INPUTS[n][1] for n in inputs)
        # the epoch is chosen on the data's own grid and cylinders, whatever the caller's config says
        grid = dict(theta0_deg=theta0, step_deg=float(cs.step_deg),
                    firing_tdc_deg=tuple(float(t) for t in cs.firing_tdc_deg), window_deg=float(cs.owner_window_deg))
        estimators = default_estimators(
            inputs, narx=narx or NarxConfig(n_inputs=len(inputs), input_names=names),
            ragd=replace(ragd or RagdConfig(), **grid), theta0_deg=theta0, step_deg=cs.step_deg,
            baselines=baselines, scaling=scaling, geometry=cs.engine.corrected_geometry(), prior=prior)
    utr, dtr, uval, dval = u[split.train], d[split.train], u[split.val], d[split.val]
    curves = {}
    for name, est in estimators.items():
        est.fit(utr, dtr, uval, dval,
                progress=(lambda e, t, v, name=name: progress(name, e, t, v)) if progress else None)
        if isinstance(est, RagdEstimator):
            curves[name] = {k: v.tolist() for k, v in est.result.curves.items()}
            curves[f"{est.kind}_best_epoch"] = est.result.best_epoch
    prov = dict(provenance or {})
    ragd_prior = getattr(estimators.get("RAGD"), "prior", None)
    prov.update({"inputs": list(inputs), "prior": ragd_prior.kind if ragd_prior is not None else "none",
                 "train_cycles": [int(c) for c in cs.cycles[split.train]],
                 "val_cycles": [int(c) for c in cs.cycles[split.val]],
                 "test_cycles": [int(c) for c in cs.cycles[split.test]]})
    return Bundle(dict(estimators), tuple(inputs), curves, prov)


def predictions(bundle: Bundle, cs) -> dict:
    """Reconstructed merged pressure (n_cycles, samples) of every method for a CycleSet."""
    u = input_arrays(cs, bundle.inputs)
    return {name: est.predict(u) for name, est in bundle.estimators.items()}


def evaluate(bundle: Bundle, cs, index=None) -> tuple[dict, dict]:
    """Summaries (method -> :func:`summarise` dict) and per-cycle errors on cycles ``index``.

    The closed-loop prediction runs over the whole CycleSet (the network's state flows
    from cycle to cycle as on a live engine); only the cycles at ``index`` are scored.
    Net IMEP and MFB50 use the recording's engine and its measured per-cylinder traces
    outside each cylinder's window (:func:`crankpress.model.evaluate.combustion_figures`).
    """
    preds = predictions(bundle, cs)
    sel = np.arange(len(cs)) if index is None else np.asarray(index)
    theta0 = cycle_theta0_deg(cs)
    geometry, p_cyl = cs.engine.corrected_geometry(), cs.pressure_bar[sel]
    per_cycle = {m: cycle_errors(p[sel], cs.merged_bar[sel], theta0_deg=theta0, step_deg=cs.step_deg,
                                 firing_tdc_deg=cs.firing_tdc_deg, window_deg=cs.owner_window_deg,
                                 geometry=geometry, p_cyl_meas_bar=p_cyl)
                 for m, p in preds.items()}
    return {m: summarise(v) for m, v in per_cycle.items()}, per_cycle


def save_bundle(stem, bundle: Bundle, *, sources=(), overwrite: bool = True) -> Path:
    """Write the bundle's files (plain JSON + npz, no pickle) together and atomically; returns
    the main JSON. None may be one of ``sources``; without ``overwrite`` none may exist."""
    return save_bundle_files(stem, bundle.estimators, bundle.inputs, bundle.curves, bundle.provenance,
                             sources=sources, overwrite=overwrite)


def load_bundle(path) -> Bundle:
    """Inverse of :func:`save_bundle` (``path``: the main JSON or the stem); reads every
    bundle written so far."""
    estimators, inputs, curves, provenance = load_bundle_files(path)
    if inputs is None:
        names = estimators["RAGD"].model.config.input_names
        inputs = tuple(k for k, v in INPUTS.items() if v[1] in names)
    return Bundle(estimators, inputs, curves, provenance)
