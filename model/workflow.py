"""Train, evaluate and predict on processed recordings: RAGD beside its baselines.

Glue between :class:`crankpress.process.dataset.CycleSet` (angle-domain arrays per cycle)
and the model stage. A trained :class:`Bundle` maps method names to estimators
(:class:`crankpress.model.estimator.Estimator`); training, scoring and prediction loop
over them. Its files (:func:`save_bundle`, :func:`load_bundle`; layout in
:mod:`crankpress.model.io`) are plain data with one stem:

* ``STEM.json`` + ``STEM.npz``: the RAGD model (best epoch), provenance (with the default
  model, :func:`choose_default`), chosen epoch;
* ``STEM.teacher_forced.json`` + ``.npz``: the teacher-forced baseline network;
* ``STEM.baselines.json``: the physical inverse's fitted constants, the average cycle and
  (under ``estimators``) the inverse models and RAGD alone;
* ``STEM.curves.json``: per-epoch training curves of both trainers.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypedDict

import numpy as np

from ..wording import plural, span
from .baselines import AverageCycle, InverseModel, LaggedInverse, PhysicalInverse, TeacherForced
from .coupling import COUPLING_RATIO_MAX, CouplingFit
from .driveline import DrivelineFit, firing_hz, identify_driveline
from .estimator import Estimator, EstimatorKind, Progress, key_of, label_of
from .evaluate import cycle_errors, summarise
from .io import load_bundle_files, save_bundle_files
from .narx import NarxConfig, Scaling
from .ragd import RagdConfig, RagdEstimator

if TYPE_CHECKING:
    from ..engine import EngineGeometry
    from ..process.dataset import CycleSet
    from .evaluate import CycleErrors
    from .narx import NarxModel

#: ``progress(label, epoch, train_rmse_bar, val_rmse_bar)`` of :func:`train_bundle`, ``label`` the method's.
LabelledProgress = Callable[[str, int, float, float], None]
#: How a bundle keys its estimators: an :class:`EstimatorKind`, or the name a file gave an extra one.
EstimatorKey = EstimatorKind | str

#: Input name (CLI) -> (CycleSet attribute or method, name with unit stored in the model).
INPUTS = {
    "alpha": ("alpha_rad_s2", "alpha_rad_s2"),
    "omega": ("omega_rad_s", "omega_rad_s"),
    "alpha_synth": ("synthesised_alpha_rad_s2", "alpha_synth_rad_s2"),
    "phase_sin": ("firing_phase_sin", "firing_phase_sin"),
    "phase_cos": ("firing_phase_cos", "firing_phase_cos"),
}
#: Every estimator of a training with a given prior, in table order (RAGD alone, trained beside RAGD by
#: :data:`AUTO_PRIOR` only, follows RAGD in a bundle; every kind: :class:`EstimatorKind`).
METHODS = (EstimatorKind.RAGD, EstimatorKind.TEACHER_FORCED, EstimatorKind.PHYSICAL_INVERSE,
           EstimatorKind.AVERAGE_CYCLE, EstimatorKind.INVERSE_MODEL, EstimatorKind.LAGGED_INVERSE)
#: Priors RAGD can learn on (``train --prior``): the estimator (None: no prior) -> what it is.
PRIORS = {None: "the network alone (the paper's model)",
          EstimatorKind.LAGGED_INVERSE: "an inverse regression on lagged accelerations (LaggedInverse); the "
                                        "network learns its residual"}
#: How ``--prior`` and the study's settings spell "no prior".
NO_PRIOR = "none"


def prior_cli(prior: EstimatorKind | None) -> str:
    """The command-line spelling of a prior (``"none"``, ``"lagged"``)."""
    return NO_PRIOR if prior is None else prior.cli


def parse_prior(text: str) -> EstimatorKind | None:
    """The prior spelled ``text`` on the command line (a :func:`prior_cli` spelling); None for "none"."""
    spellings = {prior_cli(p): p for p in PRIORS}
    if text not in spellings:
        raise ValueError(f"unknown prior {text!r}; choose from {', '.join(spellings)}")
    return spellings[text]


def input_arrays(cs: CycleSet, names: Iterable[str]) -> np.ndarray:
    """Exogenous inputs (n_cycles, samples, n_inputs) of a CycleSet by short names."""
    cols = []
    for name in names:
        if name not in INPUTS:
            raise ValueError(f"unknown input {name!r}; choose from {', '.join(INPUTS)}")
        attr = getattr(cs, INPUTS[name][0])
        cols.append(attr() if callable(attr) else attr)
    return np.stack(cols, axis=-1)


def cycle_theta0_deg(cs: CycleSet) -> float:
    """Angle of sample 0 of each cycle relative to its cycle (e.g. -120 deg)."""
    a = float(cs.theta_deg[0, 0])
    if len(cs.cycles):  # the window of engine cycle k starts 720 k after that of cycle 0
        return a - 720.0 * float(cs.cycles[0])
    return a - 720.0 * round((a + 360.0) / 720.0 - 0.5)


#: The split of a recording long enough for it: training, validation cycles and the gap before the test cycles.
DEFAULT_SPLIT = (100, 40, 10)
#: Fewest unseen test cycles the default split must leave; a shorter recording gets :data:`SPLIT_FRACTIONS`.
MIN_TEST_CYCLES = 10
#: Fractions of the usable cycles that train, validate and make the gap when the default does not fit
#: (rounded down); the rest, at least a quarter, are the unseen test cycles.
SPLIT_FRACTIONS = (0.5, 0.2, 0.05)
#: Fewest usable cycles a split is chosen for (5 training, 2 validation, 3 test cycles).
MIN_SPLIT_CYCLES = 10
#: The options that set a split (``crankpress train``), as the split errors name them.
SPLIT_OPTIONS = "--train-cycles, --val-cycles and --gap"


def split_counts(n: int) -> tuple[int, int, int]:
    """``(n_train, n_val, gap)`` chosen for ``n`` usable cycles: :data:`DEFAULT_SPLIT` when it
    leaves at least :data:`MIN_TEST_CYCLES` unseen test cycles, else :data:`SPLIT_FRACTIONS` of
    ``n`` rounded down (60 cycles: 30, 12, 3, leaving 15 to test).

    Raises
    ------
    ValueError
        Fewer than :data:`MIN_SPLIT_CYCLES`, naming the options that would fit.
    """
    if n >= sum(DEFAULT_SPLIT) + MIN_TEST_CYCLES:
        return DEFAULT_SPLIT
    if n < MIN_SPLIT_CYCLES:
        raise ValueError(f"{plural(n, 'usable cycle')} {'is' if n == 1 else 'are'} too few to choose a split (at least "
                         f"{MIN_SPLIT_CYCLES}); {_fitting_advice(n)}")
    n_train, n_val, gap = (int(f * n) for f in SPLIT_FRACTIONS)
    return n_train, n_val, gap


def _fitting_advice(n: int) -> str:
    """What to do when a split does not fit ``n`` cycles: the options with values that fit, or
    recording more cycles."""
    if n < 3:  # one training, one validation, one test cycle
        return "record more cycles (a split needs at least 3: one each to train, validate and test)"
    if n >= MIN_SPLIT_CYCLES:
        n_train, n_val, gap = split_counts(n)
        tail = "; without the three options train chooses this split"
    else:
        n_train, n_val, gap, tail = n - 2, 1, 0, ""
    return (f"give {SPLIT_OPTIONS} that fit, e.g. --train-cycles {n_train} --val-cycles {n_val} --gap {gap} "
            f"(leaves {plural(n - n_train - n_val - gap, 'unseen test cycle')}{tail}), or record more cycles")


@dataclass(frozen=True)
class Split:
    """Which cycles (indices into the CycleSet) train, validate and test; ``chosen``: the split
    was chosen for the recording (:meth:`choose`), not given."""

    train: np.ndarray
    val: np.ndarray
    test: np.ndarray
    chosen: bool = False

    @classmethod
    def sequential(cls, n: int, n_train: int = DEFAULT_SPLIT[0], n_val: int = DEFAULT_SPLIT[1],
                   gap: int = DEFAULT_SPLIT[2]) -> Split:
        """First ``n_train`` cycles train, the next ``n_val`` validate, the rest (after
        ``gap``) are the unseen test cycles.

        Raises
        ------
        ValueError
            When they leave no test cycle, naming :data:`SPLIT_OPTIONS` with values that fit.
        """
        if n_train + n_val + gap >= n:
            raise ValueError(f"{plural(n, 'cycle')} cannot hold {n_train} training + {n_val} validation cycles "
                             f"and a gap of {gap} and leave any to test; {_fitting_advice(n)}")
        idx = np.arange(n)
        return cls(idx[:n_train], idx[n_train:n_train + n_val], idx[n_train + n_val + gap:])

    @classmethod
    def choose(cls, n: int, n_train: int | None = None, n_val: int | None = None, gap: int | None = None) -> Split:
        """The split of ``n`` cycles: :func:`split_counts` when none of ``n_train``, ``n_val``,
        ``gap`` is given (``chosen`` true), else :meth:`sequential` with the given ones and
        :data:`DEFAULT_SPLIT` for the others (an error when they do not fit)."""
        if n_train is None and n_val is None and gap is None:
            return replace(cls.sequential(n, *split_counts(n)), chosen=True)
        given = [d if v is None else v for v, d in zip((n_train, n_val, gap), DEFAULT_SPLIT, strict=True)]
        return cls.sequential(n, *given)

    def describe(self, n: int) -> str:
        """``60 usable cycles: 30 training, 12 validation, gap 3, 15 unseen test cycles``."""
        gap = n - len(self.train) - len(self.val) - len(self.test)
        return (f"{plural(n, 'usable cycle')}: {len(self.train)} training, {len(self.val)} validation, gap {gap}, "
                f"{plural(len(self.test), 'unseen test cycle')}")

    def departs(self, n: int, *, held_out: bool = False) -> bool:
        """Chosen for ``n`` cycles, and other than :data:`DEFAULT_SPLIT` (:data:`CHOSEN_NOTE` says why);
        ``held_out``: the split of a held-out recording, which trains on none of its cycles by design,
        so only its validation cycles and gap are compared."""
        gap = n - len(self.train) - len(self.val) - len(self.test)
        if held_out:
            return self.chosen and (len(self.val), gap) != DEFAULT_SPLIT[1:]
        return self.chosen and (len(self.train), len(self.val), gap) != DEFAULT_SPLIT


#: What a split that :meth:`Split.departs` from the default is shown with.
CHOSEN_NOTE = (f"(chosen: the default {'/'.join(map(str, DEFAULT_SPLIT))} needs "
               f"{plural(sum(DEFAULT_SPLIT) + MIN_TEST_CYCLES, 'cycle')}; or give {SPLIT_OPTIONS})")


@dataclass
class Bundle:
    """Trained estimators of one training run.

    Attributes
    ----------
    estimators : dict
        :class:`~crankpress.model.estimator.EstimatorKind` (:data:`METHODS`) -> estimator, in
        table order; RAGD is the model itself, the others are baselines. A bundle file may
        hold estimators under other names too; they keep their name as key.
    inputs : tuple of str
        Input short names (keys of :data:`INPUTS`).
    curves : dict
        Plain data as in the file: per-epoch curves of each epoch-wise trainer (its label
        -> curves; :meth:`curves_of`) and its chosen epoch (``"<kind>_best_epoch"``, e.g.
        ``ragd_best_epoch``).
    provenance : dict
        Plain data: recording, split, inputs.
    """

    estimators: dict[EstimatorKey, Estimator]
    inputs: tuple[str, ...]
    curves: dict[str, Any] = field(default_factory=dict)
    provenance: dict[str, Any] = field(default_factory=dict)

    @property
    def model(self) -> NarxModel:
        """The RAGD network (:class:`crankpress.model.narx.NarxModel`)."""
        return _ragd_model(self.estimators)

    def curves_of(self, kind: EstimatorKind = EstimatorKind.RAGD) -> dict[str, list[float]]:
        """Per-epoch training curves of an epoch-wise trainer (``train_rmse_bar``, ``val_rmse_bar``, ...)."""
        return self.curves[kind.label]

    @property
    def best_epoch(self) -> int | None:
        """RAGD's chosen epoch (None for a bundle without curves)."""
        return self.curves.get(f"{EstimatorKind.RAGD.value}_best_epoch")

    @property
    def default(self) -> EstimatorKey:
        """The default model, the estimator ``predict`` writes (:func:`choose_default`, stored
        under :data:`DEFAULT_KEY`); RAGD for a bundle written before it was stored."""
        doc = self.provenance.get(DEFAULT_KEY) if isinstance(self.provenance, dict) else None
        if isinstance(doc, dict) and isinstance(doc.get("method"), str):
            return key_of(doc["method"])
        return EstimatorKind.RAGD

    def method(self, text: str | None, *, what: str = "the model") -> EstimatorKey:
        """The estimator ``--method text`` names (:func:`method_key`), :attr:`default` for None."""
        return self.default if text is None else method_key(self.estimators, text, what=what)


def _ragd_model(estimators: dict[EstimatorKey, Estimator]) -> NarxModel:
    ragd = estimators[EstimatorKind.RAGD]
    assert isinstance(ragd, RagdEstimator) and ragd.model is not None, "a bundle's RAGD is trained"
    return ragd.model


class _KinematicColumns(TypedDict):
    omega_index: int | None
    alpha_index: int | None


def _kinematic_columns(inputs: Sequence[str]) -> _KinematicColumns:
    """``omega_index`` / ``alpha_index`` of an inverse model on ``inputs`` (None when absent)."""
    omega = [i for i, n in enumerate(inputs) if n == "omega"]
    alpha = [i for i, n in enumerate(inputs) if n.startswith("alpha")]
    return {"omega_index": omega[0] if omega else None, "alpha_index": alpha[0] if alpha else None}


#: Clip of the lagged inverse on an identified driveline: the decoupled acceleration is the engine's
#: own and carries to a resonance outside the trained range, so its columns are not clipped (io's bound).
DRIVELINE_CLIP = 100.0


def driveline_options(fit: DrivelineFit | CouplingFit | None) -> dict[str, Any]:
    """:class:`LaggedInverse` options of an identified driveline (none for None)."""
    if fit is None:
        return {}
    return {**fit.prior_options(), "clip": DRIVELINE_CLIP}


def make_prior(prior: EstimatorKind | None, inputs: Sequence[str], step_deg: float,
               driveline: DrivelineFit | CouplingFit | None = None,
               form: dict[str, Any] | None = None) -> Estimator | None:
    """The untrained prior ``prior`` (a key of :data:`PRIORS`) on ``inputs``; None for None.

    ``driveline``: the lagged inverse regresses on the acceleration decoupled from it
    (:func:`driveline_options`); ``form``: more :class:`LaggedInverse` options (:func:`prior_form`)."""
    if prior not in PRIORS:
        raise ValueError(f"unknown prior {prior!r}; choose from {', '.join(map(prior_cli, PRIORS))}")
    if prior is None:
        return None
    cols = _kinematic_columns(inputs)
    if cols["omega_index"] is None and cols["alpha_index"] is None:
        raise ValueError(f"the {prior.cli} prior needs omega or alpha among the inputs, got {', '.join(inputs)}")
    cls = prior.estimator_class
    assert issubclass(cls, InverseModel)  # every prior of PRIORS is an inverse model on speed and acceleration
    extra = {**driveline_options(driveline), **(form or {})} if issubclass(cls, LaggedInverse) else {}
    return cls(**cols, step_deg=step_deg, **extra)


#: ``TrainSettings.driveline``: identify the driveline for the lagged-inverse prior (used when
#: :func:`identified_driveline`'s rule says so), or leave it out.
DRIVELINE_CHOICES = ("identify", "none", "nonlinear")
#: Provenance key of the driveline identification (:func:`identified_driveline`).
DRIVELINE_KEY = "driveline"


def identified_driveline(sets: Sequence[CycleSet], parts: Sequence[Split], cs: CycleSet, split: Split,
                         inputs: Sequence[str],
                         nonlinear: bool = False) -> tuple[DrivelineFit | CouplingFit | None, dict[str, Any]]:
    """The driveline the lagged-inverse prior decouples the acceleration from, and what decided it.

    The rule: with two or more recordings, every cylinder indicated and the measured ``alpha``
    and ``omega`` among the inputs, the driveline is identified from the training cycles'
    torque balance (:func:`crankpress.model.driveline.identify_driveline`) and used when
    :meth:`DrivelineFit.matters` for the trained firing frequencies. The validation cycles
    (``split.val`` of the concatenated ``cs``) do not decide: they lie at the trained speeds,
    where the lags fit the mode's response without the driveline; their RMS error with and
    without is recorded. Returns ``(fit or None, record)``, ``record`` plain data for the
    bundle's provenance (:data:`DRIVELINE_KEY`). ``nonlinear``: where the linear driveline is not
    used, also a nonlinear coupling (:func:`crankpress.model.coupling.identify_coupling`), used when
    :attr:`~crankpress.model.coupling.CouplingFit.explains_torque` (record ``coupling``).
    """
    cols = _kinematic_columns(inputs)
    n_cyl = sets[0].engine.corrected_geometry().n_cylinders
    why = ("one recording" if len(sets) < 2 else
           "needs the measured alpha and omega inputs" if not ("alpha" in inputs and "omega" in inputs
                                                               and cols["alpha_index"] == list(inputs).index("alpha"))
           else "needs the pressure of every cylinder" if any(tuple(c.cylinders) != tuple(range(1, n_cyl + 1))
                                                             for c in sets) else "")
    if why:
        return None, {"used": False, "reason": why}
    trained = [(c, p.train) for c, p in zip(sets, parts, strict=True) if len(p.train)]
    fit = identify_driveline([c for c, _ in trained], [t for _, t in trained])
    fire = [firing_hz(c, t) for c, t in trained]
    used = fit.matters((min(fire), max(fire)))
    record: dict[str, Any] = {**fit.to_dict(), "residual_ratio": fit.residual_ratio,
                              "trained_firing_hz": [min(fire), max(fire)], "used": used}
    if nonlinear and not used:
        from .coupling import identify_coupling

        nl = identify_coupling([c for c, _ in trained], [t for _, t in trained], linear=fit)
        record["coupling"] = {"used": False, "reason": "no brake torque (test_point.load_nm) recorded"} if nl is None \
            else {**nl.to_dict(), "residual_ratio": nl.residual_ratio, "used": nl.explains_torque}
        if nl is not None and nl.explains_torque:
            return nl, record
    if not fit.explains_torque:  # nothing to compare (e.g. a negative inertia)
        return None, record
    from .multi import consecutive_runs

    u, d = input_arrays(cs, inputs), cs.merged_bar
    chains = consecutive_runs(cs.cycles, np.concatenate([split.train, split.val]))
    for name, opts in (("without", {}), ("with", driveline_options(fit))):
        est = LaggedInverse(**cols, step_deg=cs.step_deg, **opts)
        est.fit(u[split.train], d[split.train], u[split.val], d[split.val], chains=chains)
        p_val = est.predict_chained(u[np.concatenate([split.train, split.val])], chains)[len(split.train):]
        record[f"validation_rmse_bar_{name}"] = float(np.sqrt(np.mean((p_val - d[split.val]) ** 2)))
    return (fit if used else None), record


#: Provenance key of :func:`prior_form`'s verdict.
PRIOR_FORM_KEY = "prior_form"
#: The nonlinear form of the lagged inverse: its acceleration columns at Chebyshev orders 1-3 (the order
#: chosen on the validation cycles), the speed column linear, so that each coefficient is still interpolated
#: between two trained speeds.
NONLINEAR_FORM: dict[str, Any] = {"orders": (1, 2, 3), "speed_order": 1}
#: :func:`prior_form` takes the nonlinear form when it divides the first-order fit's validation error (mean
#: |Pmax error|, %) by at least this. Set after looking at the study's engines and three more (the first-order
#: over the nonlinear fit's error: 0.90-1.71 on five linear drivelines and two dual-mass flywheels, on one of
#: which the nonlinear form made the unseen points 4 times worse; 4.96 on engine d, whose dual-mass
#: flywheel's twist crosses its free play and stop).
NONLINEAR_GAIN_MIN = 2.0


def prior_form(sets: Sequence[CycleSet], parts: Sequence[Split], inputs: Sequence[str],
               driveline: DrivelineFit | CouplingFit | None, names: Sequence[str] | None = None,
               ) -> tuple[dict[str, Any] | None, dict[str, Any], list[dict[str, Any]] | None]:
    """The lagged-inverse prior's form across several operating points: :data:`NONLINEAR_FORM` (returned
    as its options) where it cuts the first-order fit's validation error by :data:`NONLINEAR_GAIN_MIN` or
    more and each trained point left out is predicted by the others no worse than by the first order
    (three or more points), else None (first order); the record of what decided (plain data, for the
    provenance); and the leave-one-point-out rows of the chosen form where they were computed (the
    recordings named by ``names``, default their indices), for :func:`~crankpress.model.map_check.map_check`
    to use rather than fit again (else None).

    Each form is fitted on the training cycles of every point (:func:`~crankpress.model.map_check.fit_prior`,
    decoupling ``driveline``) and scored on their validation cycles, the mean of |Pmax error| of all of
    them; leave one point out (:func:`~crankpress.model.map_check.leave_one_point_out`) the same, pooled over
    the left-out points. Why a factor and the check between points, not the better fit: a nonlinear map of
    the accelerations is fitted on the trained points only, and between two trained speeds it can swing
    where a line does not (on the study's linear engines it made the unseen points 4-10 times worse while a
    little better at the trained ones); only where the first order misses the trained points' own cycles by
    far (a coupling whose twist crosses its free play: the crank's acceleration is then not linear in the
    gas torque) does it pay."""
    from .map_check import MIN_LOPO_POINTS, fit_prior, leave_one_point_out, score

    trained = [i for i, p in enumerate(parts) if len(p.train) and len(p.val)]
    forms = {"first_order": None, "nonlinear": NONLINEAR_FORM}
    record: dict[str, Any] = {"gain_min": NONLINEAR_GAIN_MIN, "used": False,
                              "form": {k: list(v) if isinstance(v, tuple) else v for k, v in NONLINEAR_FORM.items()}}
    if len(trained) < MIN_LOPO_POINTS:  # between the points it could not be checked
        record["reason"] = f"{len(trained)} trained points; the nonlinear form needs {MIN_LOPO_POINTS} or more"
        return None, record, None

    def pooled(values: list[tuple[float | None, int]]) -> float | None:
        ok = [(v, n) for v, n in values if v is not None]
        return sum(v * n for v, n in ok) / sum(n for _, n in ok) if ok else None

    errors: dict[str, float | None] = {}
    fits = {}
    for name, form in forms.items():
        fits[name] = fit_prior(sets, parts, trained, inputs, EstimatorKind.LAGGED_INVERSE, driveline, form)
        errors[name] = pooled([(score(fits[name], inputs, sets[i], parts[i].val)["pmax_pct"]["mean_abs"],
                                len(parts[i].val)) for i in trained])
    record["validation_pmax_pct"] = errors
    first, nonlinear = errors["first_order"], errors["nonlinear"]
    if first is None or nonlinear is None or nonlinear * NONLINEAR_GAIN_MIN > first:
        return None, record, None
    names = [str(i) for i in range(len(sets))] if names is None else list(names)
    # leave_one_point_out's own all-points fit is this one when every trained point has validation cycles
    same = trained == [i for i, p in enumerate(parts) if len(p.train)]
    rows = {name: leave_one_point_out(sets, parts, inputs, names, EstimatorKind.LAGGED_INVERSE, driveline, form,
                                      full=fits[name] if same else None)
            for name, form in forms.items()}
    lopo = {name: pooled([(r["lopo"]["pmax_pct"]["mean_abs"], r["cycles"]) for r in rows[name]]) for name in forms}
    record["left_out_pmax_pct"] = lopo
    record["used"] = lopo["nonlinear"] is not None and lopo["first_order"] is not None and \
        lopo["nonlinear"] <= lopo["first_order"]
    return (dict(NONLINEAR_FORM) if record["used"] else None), record, rows["nonlinear" if record["used"] else
                                                                             "first_order"]


def prior_form_text(record: dict[str, Any] | None) -> str | None:
    """One line on :func:`prior_form`'s record (None without one)."""
    if not record:
        return None
    e = record.get("validation_pmax_pct")
    if not e or e["first_order"] is None or e["nonlinear"] is None:
        return None
    lopo = record.get("left_out_pmax_pct")
    if record["used"]:
        verdict = "the prior takes it"
    elif lopo is None:
        verdict = f"the prior stays first order (it takes the nonlinear form from a factor {record['gain_min']:g})"
    else:
        verdict = (f"the prior stays first order: each point left out, the others predict it {lopo['nonlinear']:.2f} % "
                   f"off in that form against {lopo['first_order']:.2f} % in the first")
    return (f"prior: first order {e['first_order']:.2f} %, nonlinear in the accelerations {e['nonlinear']:.2f} % "
            f"(mean |Pmax error| on the validation cycles); {verdict}")


def driveline_text(record: dict[str, Any] | None) -> str | None:
    """One line on :func:`identified_driveline`'s record (None without one)."""
    if not record:
        return None
    if "hz" not in record:
        return f"driveline: not identified ({record['reason']})"
    lo, hi = record["trained_firing_hz"]
    found = (f"driveline identified: {record['hz']:.2f} Hz with the crank held (coupled mode "
             f"{record['two_inertia_hz']:.1f} Hz), damping ratio {record['zeta']:.3f}, inertia ratio "
             f"{record['inertia_ratio']:.2f}, torque residual {record['residual_ratio']:.0%} of that without it")
    if record["used"]:
        return f"{found}; the prior regresses on the acceleration decoupled from it"
    text = (f"{found}; not used (it must explain the torque and its coupled mode lie near the trained firing "
            f"frequencies, {span(lo, hi)} Hz)")
    nl = record.get("coupling")
    if nl is None:
        return text
    if "hz" not in nl:
        return f"{text}; dual-mass-flywheel coupling not identified ({nl['reason']})"
    return (f"{text}; dual-mass-flywheel coupling identified: {nl['hz']:.2f} Hz first stage, free play "
            f"{nl['lash_deg']:.2f} deg, stop after {nl['stop_twist_deg']:.2f} deg ({nl['stiffness_ratio']:.1f} times "
            f"stiffer), torque residual {nl['residual_ratio']:.0%} of the better linear fit's; "
            + ("the prior regresses on the acceleration decoupled from it" if nl["used"]
               else f"not used (it must leave at most {COUPLING_RATIO_MAX:.0%} of it)"))


def default_estimators(inputs: Sequence[str], *, narx: NarxConfig, ragd: RagdConfig, theta0_deg: float,
                       step_deg: float, baselines: bool = True, scaling: Scaling | None = None,
                       geometry: EngineGeometry | None = None, prior: EstimatorKind | None = None,
                       alone: bool = False,
                       driveline: DrivelineFit | CouplingFit | None = None,
                       form: dict[str, Any] | None = None) -> dict[EstimatorKey, Estimator]:
    """RAGD and the baselines that apply to ``inputs``, untrained, in table order.

    RAGD on the prior ``prior`` (:data:`PRIORS`); with ``alone`` (and a prior) also RAGD
    alone, the same network and settings without the prior. Teacher forcing (same network and
    settings as RAGD, no prior) and, when an acceleration is among the inputs, the physical
    inverse on it, unless ``baselines`` is false; the average cycle always (it costs
    nothing); then the inverse model (Dunne & Bennett style) and the lagged inverse (alone,
    so that tables show what the network adds to it) on the speed and acceleration among
    the inputs, unless ``baselines`` is false. ``driveline``: the lagged inverse's (the prior's and
    the row's) identified driveline (:func:`driveline_options`); ``form``: the lagged inverse's other options
    (the prior's and the row's, :func:`prior_form`).
    """
    K = EstimatorKind
    est: dict[EstimatorKey, Estimator] = {
        K.RAGD: RagdEstimator(narx, ragd, scaling, prior=make_prior(prior, inputs, step_deg, driveline, form))}
    if alone and prior is not None:
        est[K.RAGD_ALONE] = RagdEstimator(narx, ragd, scaling)
    if baselines:
        est[K.TEACHER_FORCED] = TeacherForced(narx, ragd, scaling)
        alpha = [i for i, n in enumerate(inputs) if n.startswith("alpha")]
        if alpha:
            est[K.PHYSICAL_INVERSE] = PhysicalInverse(geometry=geometry, input_index=alpha[0],
                                                      theta0_deg=theta0_deg, step_deg=step_deg)
    est[K.AVERAGE_CYCLE] = AverageCycle()
    if baselines:
        est[K.INVERSE_MODEL] = InverseModel(**_kinematic_columns(inputs), step_deg=step_deg)
        est[K.LAGGED_INVERSE] = LaggedInverse(**_kinematic_columns(inputs), step_deg=step_deg,
                                              **driveline_options(driveline), **(form or {}))
    return est


def train_bundle(cs: CycleSet, inputs: Sequence[str] = ("alpha", "omega"), split: Split | None = None, *,
                 narx: NarxConfig | None = None, ragd: RagdConfig | None = None, baselines: bool = True,
                 progress: LabelledProgress | None = None, provenance: dict[str, Any] | None = None,
                 scaling: Scaling | None = None, estimators: dict[EstimatorKey, Estimator] | None = None,
                 prior: EstimatorKind | None = None, alone: bool = False,
                 driveline: DrivelineFit | CouplingFit | None = None, form: dict[str, Any] | None = None) -> Bundle:
    """Train RAGD (and the baselines) on the cycles of ``split`` of a CycleSet.

    ``scaling``: the networks' input/target scaling (default: zero mean, unit std of each
    input and of the target over the training cycles); the same for RAGD and teacher forced.
    ``estimators``: EstimatorKind (or a name) -> untrained estimator, to train instead of
    :func:`default_estimators` (which ``narx``, ``ragd``, ``baselines`` and ``scaling``
    configure, with RAGD on ``prior``, a key of :data:`PRIORS`, RAGD alone beside it with ``alone``,
    and the prior's ``driveline`` and ``form``).
    ``progress(label, epoch, train_rmse_bar, val_rmse_bar)``, ``label`` the method's label.
    """
    split = split or Split.choose(len(cs))
    u = input_arrays(cs, inputs)
    d = cs.merged_bar
    theta0 = cycle_theta0_deg(cs)
    if estimators is None:
        names = tuple(INPUTS[n][1] for n in inputs)
        # the epoch is chosen on the data's own grid and cylinders, whatever the caller's config says
        grid: dict[str, Any] = dict(theta0_deg=theta0, step_deg=float(cs.step_deg),
                    firing_tdc_deg=tuple(float(t) for t in cs.firing_tdc_deg), window_deg=float(cs.owner_window_deg))
        estimators = default_estimators(
            inputs, narx=narx or NarxConfig(n_inputs=len(inputs), input_names=names),
            ragd=replace(ragd or RagdConfig(), **grid), theta0_deg=theta0, step_deg=cs.step_deg,
            baselines=baselines, scaling=scaling, geometry=cs.engine.corrected_geometry(), prior=prior, alone=alone,
            driveline=driveline, form=form)
    from .multi import consecutive_runs

    utr, dtr, uval, dval = u[split.train], d[split.train], u[split.val], d[split.val]
    # the inverse models' history and driveline filter run on through each recording's consecutive cycles
    chains = consecutive_runs(cs.cycles, np.concatenate([split.train, split.val])) if len(split.val) else None
    curves: dict[str, Any] = {}
    for name, est in estimators.items():
        label = label_of(name)
        chained = {"chains": chains} if isinstance(est, (InverseModel, RagdEstimator)) and chains else {}
        est.fit(utr, dtr, uval, dval, progress=_labelled(progress, label), **chained)
        if isinstance(est, RagdEstimator):
            assert est.result is not None  # set by fit
            curves[label] = {k: v.tolist() for k, v in est.result.curves.items()}
            curves[f"{name.value if isinstance(name, EstimatorKind) else est.kind}_best_epoch"] = est.result.best_epoch
    prov = dict(provenance or {})
    ragd_prior = getattr(estimators.get(EstimatorKind.RAGD), "prior", None)
    prov.update({"inputs": list(inputs), "prior": ragd_prior.kind if ragd_prior is not None else NO_PRIOR,
                 "train_cycles": [int(c) for c in cs.cycles[split.train]],
                 "val_cycles": [int(c) for c in cs.cycles[split.val]],
                 "test_cycles": [int(c) for c in cs.cycles[split.test]]})
    return Bundle(dict(estimators), tuple(inputs), curves, prov)


def _labelled(progress: LabelledProgress | None, label: str) -> Progress | None:
    """``progress`` of one method: ``(epoch, train, val) -> progress(label, epoch, train, val)``."""
    if progress is None:
        return None
    return lambda e, t, v: progress(label, e, t, v)


#: ``TrainSettings.prior`` meaning: RAGD on the lagged inverse and RAGD alone beside it (only RAGD
#: alone when no speed or acceleration is among the inputs).
AUTO_PRIOR = "auto"
#: ``TrainSettings.default`` meaning: the default model is chosen on the validation cycles (:func:`choose_default`).
AUTO_DEFAULT = "auto"


@dataclass(frozen=True)
class TrainSettings:
    """How :func:`train_recordings` trains: the network, RAGD and the split of every recording.

    Each recording's cycles are split by :meth:`Split.choose`: ``train_cycles``, ``val_cycles``
    and ``gap`` (None: :data:`DEFAULT_SPLIT`'s), or, when none of them is given, the split
    :func:`split_counts` chooses for that recording's cycles; with several recordings the
    training cycles are presented in interleaved blocks
    (:func:`crankpress.model.multi.multi_split`) and the networks are scaled by
    :func:`crankpress.model.multi.grid_scaling` (``velocity_scale``). An epoch
    presents ``block_cycles`` cycles (``schedule="rotate"``) or every training cycle
    (``"repeat"``). ``prior``: an :class:`EstimatorKind` of :data:`PRIORS`, None (no prior)
    or :data:`AUTO_PRIOR`. ``holdout``: index of a recording (of three or more) that is not
    trained on; its first ``val_cycles`` cycles join the validation cycles. ``default``: the
    :attr:`~EstimatorKind.cli` spelling of the estimator ``predict`` writes, or
    :data:`AUTO_DEFAULT` (:func:`choose_default`). ``driveline``: one of
    :data:`DRIVELINE_CHOICES` (the lagged-inverse prior's driveline, :func:`identified_driveline`).
    """

    inputs: tuple = ("alpha", "omega")
    hidden: int = NarxConfig.n_hidden
    input_delay: int = NarxConfig.input_delay
    output_delay: int = NarxConfig.output_delay
    epochs: int = RagdConfig.n_epochs
    train_cycles: int | None = None
    val_cycles: int | None = None
    gap: int | None = None
    block_cycles: int = RagdConfig.cycles_per_epoch
    schedule: str = RagdConfig.block_schedule
    mu: float = RagdConfig.mu_v
    alpha_rate: float = RagdConfig.alpha_v
    seed: int = RagdConfig.seed
    prior: EstimatorKind | None | str = AUTO_PRIOR
    velocity_scale: str = "mean"
    baselines: bool = True
    holdout: int | None = None
    default: str = AUTO_DEFAULT
    driveline: str = "identify"

    def __post_init__(self) -> None:
        if self.driveline not in DRIVELINE_CHOICES:
            raise ValueError(f"driveline must be one of {', '.join(DRIVELINE_CHOICES)}, got {self.driveline!r}")
        bad = [n for n in self.inputs if n not in INPUTS]
        if bad or not self.inputs:
            raise ValueError(f"inputs must be some of {', '.join(INPUTS)}; got {', '.join(self.inputs) or 'none'}")
        if self.prior != AUTO_PRIOR and self.prior not in PRIORS:
            raise ValueError(f"prior must be one of {', '.join(map(prior_cli, PRIORS))} or {AUTO_PRIOR}, "
                             f"got {self.prior!r}")
        if self.gap is not None and self.gap < 0:
            raise ValueError(f"gap must be >= 0 cycles, got {self.gap}")
        if self.default != AUTO_DEFAULT:
            spellings = [k.cli for k in EstimatorKind]
            if self.default not in spellings:
                raise ValueError(f"--default {self.default}: no such estimator; choose from {AUTO_DEFAULT}, "
                                 f"{', '.join(spellings)}")

    def prior_for(self, n_recordings: int) -> EstimatorKind | None:
        """The prior RAGD learns on with ``n_recordings`` recordings (:data:`AUTO_PRIOR`: the lagged
        inverse, when a speed or acceleration is among the inputs)."""
        if isinstance(self.prior, str):  # AUTO_PRIOR, the one string __post_init__ lets through
            cols = _kinematic_columns(self.inputs)
            kinematic = cols["omega_index"] is not None or cols["alpha_index"] is not None
            return EstimatorKind.LAGGED_INVERSE if kinematic else None
        return self.prior

    @property
    def alone(self) -> bool:
        """RAGD alone is trained beside RAGD on its prior (:data:`AUTO_PRIOR`)."""
        return self.prior == AUTO_PRIOR


@dataclass
class Training:
    """What :func:`train_recordings` returns (and hands to its ``announce`` before training).

    Attributes
    ----------
    cycles : CycleSet
        The cycles trained on (all recordings' cycles concatenated when there are several).
    split : Split
        Indices into ``cycles``.
    sets : list of CycleSet
        The recordings, in the order given.
    parts : list of Split
        Per recording, indices into its own CycleSet (``parts[i].test``: its unseen cycles).
    names : list of str
        How the recordings are named (file names for files).
    prior : EstimatorKind or None
        The prior RAGD learns on.
    holdout : int or None
        Index of the recording not trained on (validation and test only).
    bundle : Bundle or None
        The trained estimators (None until trained); its provenance names every recording
        and its cycles.
    """

    cycles: CycleSet
    split: Split
    sets: list[CycleSet]
    parts: list[Split]
    names: list[str]
    prior: EstimatorKind | None
    holdout: int | None = None
    bundle: Bundle | None = None

    @property
    def trained(self) -> Bundle:
        """:attr:`bundle`, once trained (ValueError before: inside ``announce``)."""
        if self.bundle is None:
            raise ValueError("not trained yet: the bundle is set when train_recordings returns")
        return self.bundle


def _shown(v: Any) -> str:
    """An engine metadata value in a message: floats to 6 digits, lists of them alike."""
    if isinstance(v, float):
        return f"{v:.6g}"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_shown(x) for x in v) + "]"
    return repr(v)


def _same_engine(sets: Sequence[CycleSet], names: Sequence[str]) -> None:
    """ValueError naming the recording, and each entry of its engine description that differs from the
    first recording's (``tdc_offset_deg 30.0 (a.mcap: 0.0)``), when they are not one description; or
    when one was processed with a crank calibration and the other without (:func:`multi.crank_frame_of`)."""
    first = sets[0].engine.to_metadata()
    for cs, name in zip(sets[1:], names[1:], strict=True):
        meta = cs.engine.to_metadata()
        if meta != first:
            diffs = ", ".join(f"{k} {_shown(meta.get(k))} ({names[0]}: {_shown(first.get(k))})"
                              for k in sorted({*meta, *first}) if meta.get(k) != first.get(k))
            raise ValueError(f"{name}: its engine description differs from that of {names[0]}: {diffs}; one model is "
                             "trained on one engine description: give the same to every recording (train --engine "
                             "FILE) if they are of one engine, else train a model per engine")
    from .multi import crank_frame_of  # the TDC offsets agree (above): the calibration alone can differ

    frame = crank_frame_of(sets[0])
    for cs, name in zip(sets[1:], names[1:], strict=True):
        other = crank_frame_of(cs)
        if frame is not None and other is not None and frame["calibrated"] != other["calibrated"]:
            done, not_done = (name, names[0]) if other["calibrated"] else (names[0], name)
            raise ValueError(f"{done} was processed with a crank calibration (--encoder or --tooth-calibration), "
                             f"{not_done} without: the kinematics of {not_done} carry the crank signal's mark errors, "
                             f"those of {done} not, and one model cannot learn both; process every recording of one "
                             "model the same way (with the calibration)")


def _recording_provenance(name: str, cs: CycleSet) -> dict[str, Any]:
    return {"recording": name, **{f"recording_{k}": v for k, v in cs.metadata.get("provenance", {}).items()},
            "test_point": cs.metadata.get("test_point", {})}


def check_distinct(paths: Sequence[str | Path]) -> None:
    """ValueError when a recording file is among ``paths`` twice."""
    if len({Path(p).resolve() for p in paths}) != len(paths):
        raise ValueError(f"a recording is given twice ({', '.join(map(str, paths))}); give each operating point once")


def train_recordings(recordings: Iterable[str | Path | CycleSet], settings: TrainSettings | None = None, *,
                     names: Sequence[str] | None = None, progress: LabelledProgress | None = None,
                     announce: Callable[[Training], None] | None = None) -> Training:
    """Train RAGD (and the baselines) on one or several processed recordings.

    The one way to do it (``crankpress train``, the demo and the study call it).

    Parameters
    ----------
    recordings : sequence of path or CycleSet
        Processed recordings (``crankpress process``), each one operating point; paths are
        read by :func:`crankpress.process.dataset.load_cycles`.
    settings : TrainSettings
    names : sequence of str, optional
        What the errors and the provenance call each recording; default the file names of
        paths, ``recording N`` for CycleSets.
    progress : callable, optional
        ``progress(label, epoch, train_rmse_bar, val_rmse_bar)``.
    announce : callable, optional
        ``announce(training)`` before training (``training.bundle`` None), e.g. to print the split.

    Raises
    ------
    ValueError
        No recording, one given twice, a holdout with fewer than three, recordings whose
        engines or cycles (samples per cycle, angle step, cylinders) differ, or too few
        cycles for the split; the message names the recording.
    """
    from ..process.dataset import load_cycles
    from .map_check import map_check
    from .multi import VALIDITY_KEY, grid_scaling, multi_split, validity_range

    s = settings or TrainSettings()
    recordings = list(recordings)
    if not recordings:
        raise ValueError("no recording to train on")
    paths = [Path(r) if isinstance(r, (str, Path)) else None for r in recordings]
    if names is None:
        names = [p.name if p is not None else f"recording {i + 1}" for i, p in enumerate(paths)]
    names = [str(n) for n in names]
    where = [str(p) if p is not None else n for p, n in zip(paths, names, strict=True)]
    check_distinct([p for p in paths if p is not None])
    if s.holdout is not None and not (len(recordings) >= 3 and 0 <= s.holdout < len(recordings)):
        raise ValueError(f"holdout {s.holdout}: needs three or more recordings (at least two to train on) and the "
                         f"index of one of them, got {len(recordings)} recordings")
    sets: list[CycleSet] = []
    for p, r in zip(paths, recordings, strict=True):
        if p is None:
            assert not isinstance(r, (str, Path))  # p is None for the CycleSets
            sets.append(r)
        else:
            sets.append(load_cycles(p))
    prior = s.prior_for(len(sets))
    if len(sets) == 1:  # one operating point: the single-recording protocol
        cs = sets[0]
        try:
            split = Split.choose(len(cs), s.train_cycles, s.val_cycles, s.gap)
        except ValueError as exc:
            raise ValueError(f"{where[0]}: {exc}") from None
        parts, scaling = [split], None
        prov = _recording_provenance(names[0], cs)
    else:
        _same_engine(sets, where)
        ms = multi_split(sets, n_train=s.train_cycles, n_val=s.val_cycles, gap=s.gap, block_cycles=s.block_cycles,
                         holdout=s.holdout, names=where)
        cs, split, parts = ms.cycles, ms.split, ms.parts
        scaling = grid_scaling(input_arrays(cs, s.inputs)[split.train], cs.merged_bar[split.train], s.inputs,
                               s.velocity_scale)
        recs = [{**_recording_provenance(n, c), "role": "holdout" if i == s.holdout else "train",
                 **{f"{k}_cycles": [int(x) for x in c.cycles[getattr(part, k)]] for k in ("train", "val", "test")}}
                for i, (n, c, part) in enumerate(zip(names, sets, parts, strict=True))]
        prov = {"recording": ", ".join(names), "recordings": recs,
                "holdout_point": None if s.holdout is None else names[s.holdout]}
    prov[VALIDITY_KEY] = validity_range(sets, [p.train for p in parts], sets[0].engine)
    out = Training(cs, split, sets, parts, names, prior, s.holdout)
    narx = NarxConfig(n_inputs=len(s.inputs), input_delay=s.input_delay, output_delay=s.output_delay,
                      n_hidden=s.hidden, input_names=tuple(INPUTS[n][1] for n in s.inputs))
    ragd = RagdConfig(n_epochs=s.epochs, cycles_per_epoch=len(split.train) if s.schedule == "repeat"
                      else s.block_cycles, block_schedule=s.schedule, mu_v=s.mu, mu_w=s.mu, alpha_v=s.alpha_rate,
                      alpha_w=s.alpha_rate, seed=s.seed, theta0_deg=cycle_theta0_deg(cs))
    if s.default != AUTO_DEFAULT:  # refused before the training, not after it
        planned = default_estimators(s.inputs, narx=narx, ragd=ragd, theta0_deg=0.0, step_deg=float(cs.step_deg),
                                     baselines=s.baselines, prior=prior, alone=s.alone)
        try:
            method_key(planned, s.default, option="--default", what="this training")
        except ValueError as exc:  # say which option trains the one asked for
            wanted = next((k for k in EstimatorKind if s.default in (k.cli, k.label)), None)
            if wanted is EstimatorKind.RAGD_ALONE:
                hint = ", or give --prior auto (it trains RAGD alone beside RAGD on its prior)"
            elif wanted not in (None, EstimatorKind.RAGD, EstimatorKind.AVERAGE_CYCLE) and not s.baselines:
                hint = ", or leave out --no-baselines (it trains the baselines)"
            else:
                hint = ""
            raise ValueError(f"{exc}{hint}") from None
    if announce is not None:
        announce(out)
    driveline, form, lopo = None, None, None
    if prior is EstimatorKind.LAGGED_INVERSE and s.driveline != "none":
        driveline, prov[DRIVELINE_KEY] = identified_driveline(sets, parts, cs, split, s.inputs,
                                                              nonlinear=s.driveline == "nonlinear")
    if prior is EstimatorKind.LAGGED_INVERSE and len(sets) > 1:
        form, prov[PRIOR_FORM_KEY], lopo = prior_form(sets, parts, s.inputs, driveline, names)
    bundle = train_bundle(cs, s.inputs, split, narx=narx, ragd=ragd, baselines=s.baselines, progress=progress,
                          provenance=prov, scaling=scaling, prior=prior, alone=s.alone, driveline=driveline,
                          form=form)
    if len(sets) > 1:  # the per-recording cycle lists are in "recordings"
        for k in ("train_cycles", "val_cycles", "test_cycles"):
            bundle.provenance.pop(k)
    bundle.provenance[VALIDATION_KEY] = validation_scores(bundle, sets, [p.val for p in parts])
    forced = None if s.default == AUTO_DEFAULT else method_key(bundle.estimators, s.default)
    bundle.provenance[DEFAULT_KEY] = choose_default(bundle, several_points=len(sets) > 1,
                                                    holdout=s.holdout is not None, forced=forced)
    bundle.provenance.update(map_check(sets, parts, s.inputs, names, driveline=driveline, form=form,
                                         lopo=lopo))  # leave one out
    from .uncertainty import UNCERTAINTY_KEY, calibrate_points

    bundle.provenance[UNCERTAINTY_KEY] = calibrate_points(bundle, sets, [p.val for p in parts])
    out.bundle = bundle
    return out


#: Provenance key of every method's score on the validation cycles (:func:`validation_scores`).
VALIDATION_KEY = "validation"


def validation_scores(bundle: Bundle, sets: Sequence[CycleSet], indices: Sequence[np.ndarray]) -> dict[str, Any]:
    """Every method's :func:`~crankpress.model.evaluate.rank_value` on the validation cycles
    ``indices[i]`` of ``sets[i]`` (pooled; closed loop over each recording), as plain data:
    ``{"figure": ..., "cycles": n, "scores": {label: value or None}}``. The best of them
    (:func:`~crankpress.model.evaluate.best_method`) is the row to trust: chosen on cycles
    that neither trained nor test."""
    from .evaluate import RANK_FIGURE, rank_value
    from .multi import evaluate_points

    per_point, pooled = evaluate_points(bundle, sets, indices)
    summaries = pooled if pooled is not None else per_point[0]
    scores = {label_of(k): rank_value(v) for k, v in summaries.items()}
    return {"figure": ".".join(RANK_FIGURE), "cycles": int(sum(len(i) for i in indices)),
            "scores": {k: (v if np.isfinite(v) else None) for k, v in scores.items()}}


def validation_of(bundle: Bundle) -> dict[EstimatorKey, float | None] | None:
    """The bundle's validation scores by its keys (:func:`validation_scores`); None for a model
    trained before they were stored, or with scores of none of its methods."""
    doc = bundle.provenance.get(VALIDATION_KEY) if isinstance(bundle.provenance, dict) else None
    scores = doc.get("scores") if isinstance(doc, dict) else None
    if not isinstance(scores, dict):
        return None
    out: dict[EstimatorKey, float | None] = {}
    for key in bundle.estimators:
        v = scores.get(label_of(key))
        out[key] = float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else None
    return out if any(v is not None for v in out.values()) else None


#: Provenance key of the default model, the estimator ``predict`` writes, and why (:func:`choose_default`).
DEFAULT_KEY = "default"


def between_points(est: Estimator) -> bool:
    """Whether ``est`` models how the response changes with speed between trained operating
    points: it is one of the :data:`PRIORS` (fitted alone) or a network on one. The network
    alone and the per-angle regressions learn each trained point's cycle shape, not its
    dependence on speed."""
    priors = {k.class_kind for k in PRIORS if k is not None}
    prior = getattr(est, "prior", None)
    return est.kind in priors or (prior is not None and prior.kind in priors)


def default_candidates(bundle: Bundle, *, several_points: bool, holdout: bool) -> list[EstimatorKey]:
    """The estimators the default model is chosen among (:func:`choose_default`): all of them
    with one operating point, or when a held-out point is among the validation cycles; else
    (several points, validated only at trained ones, which cannot show an error between them)
    those that model the speed dependence between points (:func:`between_points`)."""
    if several_points and not holdout:
        return [k for k, est in bundle.estimators.items() if between_points(est)]
    return list(bundle.estimators)


def choose_default(bundle: Bundle, *, several_points: bool, holdout: bool,
                   forced: EstimatorKey | None = None) -> dict[str, Any]:
    """The default model of a trained bundle, as plain data for its provenance (:data:`DEFAULT_KEY`).

    The rule: of the :func:`default_candidates`, the best on the validation cycles by the
    ranking that marks the best row of the tables (:func:`~crankpress.model.evaluate.best_method`
    of the :data:`VALIDATION_KEY` scores, mean |Pmax error| %); RAGD when none of them has a
    score. ``forced`` (``train --default``) overrides it. Returns ``{"method": label, "rule":
    "validation" | "forced" | "fallback", "value": its score, "runner_up": label, "runner_up_value",
    "candidates": [labels], "reason": text}``.
    """
    from .evaluate import best_method

    scores = validation_of(bundle) or {}
    cands = default_candidates(bundle, several_points=several_points, holdout=holdout)
    ranked = {k: scores.get(k) for k in cands}
    best = best_method(ranked)
    if several_points and not holdout:
        among = ("of those that model the speed dependence between the trained points (the validation cycles lie "
                 "at trained points and cannot show an error between them; give --holdout-point FILE to choose "
                 "among all)")
    else:
        among = "of all methods" + (" (the validation cycles include the held-out point)" if holdout else "")
    if forced is not None:
        method, rule, reason = forced, "forced", "chosen by --default"
    elif best is not None:
        method, rule, reason = best, "validation", f"the best on the validation cycles {among}"
    else:
        method, rule = EstimatorKind.RAGD, "fallback"
        reason = f"no estimator {among.removeprefix('of ')} has a validation score"
    rest = best_method({k: v for k, v in ranked.items() if k != method})
    return {"method": label_of(method), "rule": rule, "value": scores.get(method),
            "runner_up": None if rest is None else label_of(rest),
            "runner_up_value": None if rest is None else scores.get(rest),
            "candidates": [label_of(k) for k in cands], "reason": reason}


def method_key(estimators: Mapping[EstimatorKey, Any], text: str, *, option: str = "--method",
               what: str = "the model") -> EstimatorKey:
    """The key of ``estimators`` spelled ``text`` (its :attr:`~EstimatorKind.cli` spelling or its
    label); ValueError naming ``option`` and the spellings of those there are otherwise."""
    for k in estimators:
        if text in (k.cli if isinstance(k, EstimatorKind) else k, label_of(k)):
            return k
    have = ", ".join(k.cli if isinstance(k, EstimatorKind) else repr(k) for k in estimators)
    raise ValueError(f"{option} {text}: {what} has no such estimator; it has {have}; name one of them")


def predictions(bundle: Bundle, cs: CycleSet) -> dict[EstimatorKey, np.ndarray]:
    """Reconstructed merged pressure (n_cycles, samples) of every method for a CycleSet."""
    u = input_arrays(cs, bundle.inputs)
    return {name: est.predict(u) for name, est in bundle.estimators.items()}


def evaluate(bundle: Bundle, cs: CycleSet,
             index: np.ndarray | Sequence[int] | None = None) -> tuple[dict[EstimatorKey, dict[str, Any]],
                                                                      dict[EstimatorKey, CycleErrors]]:
    """Summaries (EstimatorKind -> :func:`summarise` dict) and per-cycle errors on cycles ``index``.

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


def save_bundle(stem: str | Path, bundle: Bundle, *, sources: Sequence[str | Path | None] = (),
                overwrite: bool = True) -> Path:
    """Write the bundle's files (plain JSON + npz, no pickle) together and atomically; returns
    the main JSON. None may be one of ``sources``; without ``overwrite`` none may exist."""
    return save_bundle_files(stem, bundle.estimators, bundle.inputs, bundle.curves, bundle.provenance,
                             sources=sources, overwrite=overwrite)


def load_bundle(path: str | Path) -> Bundle:
    """Inverse of :func:`save_bundle` (``path``: the main JSON or the stem); reads every
    bundle written so far."""
    estimators, inputs, curves, provenance = load_bundle_files(path)
    names = _ragd_model(estimators).config.input_names
    if inputs is None:  # in the network's order (each input's column)
        inputs = tuple(k for n in names for k, v in INPUTS.items() if v[1] == n)
    if EstimatorKind.RAGD_ALONE in estimators:  # stored among the extra estimators; in a table it follows RAGD
        order = [EstimatorKind.RAGD, EstimatorKind.RAGD_ALONE]
        estimators = {k: estimators[k] for k in [*order, *(k for k in estimators if k not in order)]}
    bundle = Bundle(estimators, inputs, curves, provenance)
    p = Path(path)
    check_bundle(bundle, p if p.suffix == ".json" else p.with_name(p.name + ".json"))
    return bundle


def check_bundle(bundle: Bundle, file: str | Path) -> None:
    """What no single estimator's document can tell: the bundle's inputs are known, one per
    input of the RAGD network, in its order (:data:`INPUTS`), every estimator's input column
    is one of them, its validity range is what ``crankpress train`` writes
    (:func:`crankpress.model.multi.validity_of`) and its default model is one of its estimators.

    Raises
    ------
    ModelFileError
        Naming ``file``, the entry and its value, and what to do.
    """
    from .io import RETRAIN, ModelFileError
    from .multi import validity_of

    names = list(_ragd_model(bundle.estimators).config.input_names)
    inputs = list(bundle.inputs)
    expected = [INPUTS[n][1] if n in INPUTS else None for n in inputs]
    if not inputs or expected != names:
        known = ", ".join(f"{k} ({v[1]})" for k, v in INPUTS.items())
        raise ModelFileError(f"{file}: inputs {inputs} do not match the network's config.input_names {names}; "
                             f"expected one of {known} per network input, in its order; {RETRAIN}")
    for key, est in bundle.estimators.items():
        for attr in ("input_index", "omega_index", "alpha_index"):
            col = getattr(est, attr, None)
            if col is not None and not 0 <= col < len(inputs):
                raise ModelFileError(f"{file}: estimator {label_of(key)!r}: {attr} = {col}, the model has "
                                     f"{len(inputs)} inputs ({', '.join(inputs)}); {RETRAIN}")
    try:
        validity_of(bundle)
    except ValueError as exc:
        raise ModelFileError(f"{file}: {exc}") from None
    if bundle.default not in bundle.estimators:
        raise ModelFileError(f"{file}: provenance.{DEFAULT_KEY}.method = {label_of(bundle.default)!r}, not an "
                             f"estimator of the model ({', '.join(map(label_of, bundle.estimators))}); {RETRAIN}")
