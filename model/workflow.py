"""Train, evaluate and predict on processed recordings: RAGD beside its three baselines.

Glue between :class:`crankpress.process.dataset.CycleSet` (angle-domain arrays per cycle)
and the model stage. A trained *bundle* is four plain-data files with one stem:

* ``STEM.json`` + ``STEM.npz``: the RAGD model (best epoch), provenance, chosen epoch;
* ``STEM.teacher_forced.json`` + ``.npz``: the teacher-forced baseline network;
* ``STEM.baselines.json``: the physical inverse's fitted constants and the average cycle;
* ``STEM.curves.json``: per-epoch training curves of both trainers.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from .baselines import AverageCycle, PhysicalInverse, train_teacher_forced
from .evaluate import cycle_metrics, summarise
from .io import load_model, save_model
from .narx import NarxConfig, Scaling, predict_closed_loop
from .ragd import RagdConfig, train_ragd

#: Input name (CLI) -> (CycleSet attribute or method, name with unit stored in the model).
INPUTS = {
    "alpha": ("alpha_rad_s2", "alpha_rad_s2"),
    "omega": ("omega_rad_s", "omega_rad_s"),
    "alpha_synth": ("synthesised_alpha_rad_s2", "alpha_synth_rad_s2"),
}
METHODS = ("RAGD", "teacher forced", "physical inverse", "average cycle")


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
    """A trained RAGD model and its baselines."""

    ragd: object
    teacher_forced: object | None
    physical: PhysicalInverse | None
    average: AverageCycle
    inputs: tuple
    curves: dict = field(default_factory=dict)
    provenance: dict = field(default_factory=dict)


def train_bundle(cs, inputs=("alpha", "omega"), split: Split | None = None, *, narx: NarxConfig | None = None,
                 ragd: RagdConfig | None = None, baselines: bool = True, progress=None, provenance=None,
                 scaling: Scaling | None = None) -> Bundle:
    """Train RAGD (and the baselines) on the cycles of ``split`` of a CycleSet.

    ``scaling``: the networks' input/target scaling (default: zero mean, unit std of each
    input and of the target over the training cycles); the same for RAGD and teacher forced.
    """
    split = split or Split.sequential(len(cs))
    u = input_arrays(cs, inputs)
    d = cs.merged_bar
    theta0 = cycle_theta0_deg(cs)
    cfg = ragd or RagdConfig(theta0_deg=theta0)
    names = tuple(INPUTS[n][1] for n in inputs)
    narx = narx or NarxConfig(n_inputs=len(inputs), input_names=names)
    utr, dtr, uval, dval = u[split.train], d[split.train], u[split.val], d[split.val]
    res = train_ragd(utr, dtr, uval, dval, cfg, narx, scaling=scaling,
                     progress=(lambda e, t, v: progress("RAGD", e, t, v)) if progress else None)
    prov = dict(provenance or {})
    prov.update({"inputs": list(inputs), "train_cycles": [int(c) for c in cs.cycles[split.train]],
                 "val_cycles": [int(c) for c in cs.cycles[split.val]],
                 "test_cycles": [int(c) for c in cs.cycles[split.test]]})
    curves = {"RAGD": {k: v.tolist() for k, v in res.curves.items()}, "ragd_best_epoch": res.best_epoch}
    tf = phys = None
    if baselines:
        tf_res = train_teacher_forced(utr, dtr, uval, dval, cfg, narx, scaling=scaling,
                                      progress=(lambda e, t, v: progress("teacher forced", e, t, v))
                                      if progress else None)
        tf = tf_res.model
        curves["teacher forced"] = {k: v.tolist() for k, v in tf_res.curves.items()}
        curves["teacher_forced_best_epoch"] = tf_res.best_epoch
        if "alpha" in inputs or "alpha_synth" in inputs:
            col = [i for i, n in enumerate(inputs) if n.startswith("alpha")][0]
            phys = PhysicalInverse(input_index=col, theta0_deg=theta0, step_deg=cs.step_deg).fit(utr, dtr)
    avg = AverageCycle().fit(utr, dtr)
    return Bundle(res.model, tf, phys, avg, tuple(inputs), curves, prov)


def predictions(bundle: Bundle, cs) -> dict:
    """Reconstructed merged pressure (n_cycles, samples) of every method for a CycleSet."""
    u = input_arrays(cs, bundle.inputs)
    out = {"RAGD": predict_closed_loop(bundle.ragd, u)}
    if bundle.teacher_forced is not None:
        out["teacher forced"] = predict_closed_loop(bundle.teacher_forced, u)
    if bundle.physical is not None:
        out["physical inverse"] = bundle.physical.predict(u)
    out["average cycle"] = bundle.average.predict(u)
    return out


def evaluate(bundle: Bundle, cs, index=None) -> tuple[dict, dict]:
    """Summaries (method -> :func:`summarise` dict) and per-cycle metrics on cycles ``index``.

    The closed-loop prediction runs over the whole CycleSet (the network's state flows
    from cycle to cycle as on a live engine); only the cycles at ``index`` are scored.
    """
    preds = predictions(bundle, cs)
    sel = np.arange(len(cs)) if index is None else np.asarray(index)
    theta0 = cycle_theta0_deg(cs)
    per_cycle = {m: cycle_metrics(p[sel], cs.merged_bar[sel], theta0_deg=theta0, step_deg=cs.step_deg)
                 for m, p in preds.items()}
    return {m: summarise(v) for m, v in per_cycle.items()}, per_cycle


def save_bundle(stem, bundle: Bundle) -> Path:
    """Write the bundle's files (plain JSON + npz, no pickle); returns the main JSON."""
    stem = Path(stem)
    stem = stem.with_suffix("") if stem.suffix == ".json" else stem
    main = save_model(stem, bundle.ragd, bundle.provenance)
    if bundle.teacher_forced is not None:
        save_model(stem.with_name(stem.name + ".teacher_forced"), bundle.teacher_forced, bundle.provenance)
    phys = None
    if bundle.physical is not None:
        phys = {k: (float(v) if isinstance(v, (float, np.floating)) else v)
                for k, v in asdict(bundle.physical).items() if k != "geometry"}
        phys["eps_fractions"] = list(phys["eps_fractions"])
    doc = {"inputs": list(bundle.inputs), "physical_inverse": phys,
           "average_cycle_bar": [float(v) for v in bundle.average.mean_cycle_bar]}
    stem.with_name(stem.name + ".baselines.json").write_text(json.dumps(doc, indent=1))
    stem.with_name(stem.name + ".curves.json").write_text(json.dumps(bundle.curves))
    return main


def load_bundle(path) -> Bundle:
    """Inverse of :func:`save_bundle` (``path``: the main JSON or the stem)."""
    p = Path(path)
    stem = p.with_suffix("") if p.suffix == ".json" else p
    ragd = load_model(stem)
    tf_path = stem.with_name(stem.name + ".teacher_forced.json")
    tf = load_model(tf_path) if tf_path.exists() else None
    base_path = stem.with_name(stem.name + ".baselines.json")
    doc = json.loads(base_path.read_text()) if base_path.exists() else {}
    phys = None
    if doc.get("physical_inverse"):
        d = dict(doc["physical_inverse"])
        d["eps_fractions"] = tuple(d["eps_fractions"])
        phys = PhysicalInverse(**d)
    avg = AverageCycle(np.asarray(doc.get("average_cycle_bar", []), dtype=np.float64))
    curves_path = stem.with_name(stem.name + ".curves.json")
    curves = json.loads(curves_path.read_text()) if curves_path.exists() else {}
    inputs = tuple(doc.get("inputs") or [k for k, v in INPUTS.items() if v[1] in ragd.config.input_names])
    return Bundle(ragd, tf, phys, avg, inputs, curves, ragd.info.get("provenance", {}))
