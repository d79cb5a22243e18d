"""The error bar of a reconstructed cycle: a 1-sigma per figure, calibrated on the validation cycles.

Three figures per cycle and cylinder (:data:`FIGURES`): Pmax in % of Pmax, the angle of Pmax
in deg, the net IMEP in % of the net IMEP. For each estimator of a bundle, ``train`` stores
the 1-sigma of its errors on the validation cycles (cycles that neither trained nor test):
half the band that holds :data:`COVERAGE` of a new error of their mean and spread, widened for
the few cycles it rests on (:func:`prediction_sigma`), pooled and, with several trained
points, per point (:func:`calibrate`, :func:`calibrate_points`), as plain JSON under
``provenance["uncertainty"]``. A cycle's cycle term is interpolated between the points' sigmas
at its speed and load (:func:`point_sigma`). An optional map term
(``provenance["map_uncertainty"]``, written by the map check) grows with the distance of a
cycle's speed and load from the trained points (:func:`map_sigma`); the two add in quadrature
(:func:`cycle_sigma`). For a network on a prior, a cycle whose figures lie further from the
prior's than on the validation cycles adds that excess (:func:`prior_gap`, :func:`gap_sigma`;
:func:`band_of` adds all three). ``predict`` writes the 2-sigma half widths
(:func:`half_widths`, :data:`BAND_FIELDS`) and warns beyond :data:`MAX_BAND_PCT`;
:func:`coverage` says how often the true figure lies inside them (docs/model.md, "The error bar").

Example
-------
>>> import numpy as np
>>> round(inflation(1000), 3), round(inflation(10), 3)
(1.03, 1.434)
>>> sigma, n = prediction_sigma(np.array([[1.0], [-1.0]] * 20))
>>> n, round(sigma, 3)
(40, 1.037)
>>> doc = {"format": 1, "points": [[1000.0, 10.0], [2000.0, 20.0]], "speed_scale_rpm": 500.0,
...        "load_scale_nm": 10.0, "per_distance": {"pmax_pct": 1.0, "theta_deg": 0.2, "imep_pct": 0.5}}
>>> {k: round(float(v), 3) for k, v in map_sigma(doc, 1500.0, 15.0).items()}
{'pmax_pct': 1.118, 'theta_deg': 0.224, 'imep_pct': 0.559}
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

if TYPE_CHECKING:
    from ..process.dataset import CycleSet
    from .evaluate import CycleErrors
    from .workflow import Bundle, EstimatorKey

__all__ = ["FIGURES", "BAND_FIELDS", "UNCERTAINTY_KEY", "MAP_KEY", "FORMAT", "FORMATS_READ", "MAP_FORMAT",
           "MAP_FORMATS_READ",
           "CONFIDENCE", "COVERAGE", "BAND_SIGMAS", "MAX_BAND_PCT", "inflation", "figure_errors", "calibrated_sigma",
           "prediction_sigma", "shrunk", "calibrate", "calibrate_points", "prior_gap", "sigma_of", "point_sigma",
           "gap_sigma", "map_sigma", "cycle_sigma", "half_widths", "band_of", "coverage", "wide_cycles"]

#: The figures of the error bar: key -> what it is (unit).
FIGURES = {"pmax_pct": "Pmax, % of Pmax", "theta_deg": "angle of Pmax, deg",
           "imep_pct": "net IMEP, % of the net IMEP"}
#: Figure -> the ``CycleMetrics`` field of its 2-sigma half width in a predicted recording
#: (bar, deg, bar: the relative sigmas times the reconstruction's own Pmax and net IMEP).
BAND_FIELDS = {"pmax_pct": "pmax_band_bar", "theta_deg": "theta_pmax_band_deg", "imep_pct": "imep_net_band_bar"}
#: Provenance keys: the calibration (:func:`calibrate`) and the map term (:func:`map_sigma`).
UNCERTAINTY_KEY = "uncertainty"
MAP_KEY = "map_uncertainty"
#: Version of the calibration document ``train`` writes: 2, the prediction sigmas pooled and per trained
#: point (:func:`prediction_sigma`); 1, one pooled RMS with the chi-square bound (:func:`calibrated_sigma`),
#: still read and used as written (:data:`FORMATS_READ`).
FORMAT = 2
FORMATS_READ = (1, 2)
#: Version of the map term's document (:func:`map_sigma`): 2 adds ``mode_floors``; 1 (without them) is
#: still read and used as written (:data:`MAP_FORMATS_READ`).
MAP_FORMAT = 2
MAP_FORMATS_READ = (1, 2)
#: Confidence of the small-sample upper bound on sigma of format 1 (:func:`inflation`).
CONFIDENCE = 0.90
#: Share of a new error the stated +-:data:`BAND_SIGMAS` band is calibrated to hold (:func:`prediction_sigma`).
COVERAGE = 0.95
#: The band is +- this many sigmas (about 95 % of a normal error).
BAND_SIGMAS = 2.0
#: Widest 2-sigma half width of Pmax, % of the reconstructed Pmax, that ``predict`` accepts without a
#: warning (``--max-band-pct``): past it a cycle's Pmax is no better known than the cycle-to-cycle
#: spread of a firing engine (a COV of Pmax of 3-5 %), and more than twice the accuracy the
#: model is trained to (2 % at an unseen point).
MAX_BAND_PCT = 5.0


def inflation(n: int) -> float:
    """Factor on an RMS of ``n`` errors that makes it the :data:`CONFIDENCE` upper bound of sigma:
    ``sqrt(n / chi2.ppf(1 - CONFIDENCE, n))`` (n chi-square degrees of freedom: the RMS about
    zero, the bias included). 1.26 for 10 cycles, 1.09 for 100; ``n`` < 1: ValueError."""
    from scipy.stats import chi2

    if n < 1:
        raise ValueError(f"an RMS needs at least one error, got {n}")
    return float(np.sqrt(n / chi2.ppf(1.0 - CONFIDENCE, n)))


def figure_errors(errors: CycleErrors) -> dict[str, np.ndarray]:
    """The errors (n_cycles, n_cyl) of each of :data:`FIGURES` (``pmax_err_pct``, ``theta_err_deg``,
    ``imep_err_pct``; NaN where not computed)."""
    return {"pmax_pct": errors.pmax_err_pct, "theta_deg": errors.theta_err_deg, "imep_pct": errors.imep_err_pct}


def calibrated_sigma(errors: ArrayLike) -> tuple[float | None, int]:
    """``(sigma, n)`` of errors (n_cycles, n_cyl): the RMS of the finite ones times
    :func:`inflation` of ``n``, the cycles with a finite error (the cylinders of one cycle
    are not independent draws); ``(None, 0)`` with none."""
    a = np.asarray(errors, dtype=np.float64)
    a = a.reshape(a.shape[0], -1) if a.ndim else a.reshape(1, 1)
    finite = np.isfinite(a)
    n = int(finite.any(axis=1).sum())
    if n == 0:
        return None, 0
    rms = float(np.sqrt(np.mean(a[finite] ** 2)))
    return rms * inflation(n), n


def prediction_sigma(errors: ArrayLike) -> tuple[float | None, int]:
    """``(sigma, n)`` of errors (n_cycles, n_cyl): ``sigma = h / BAND_SIGMAS``, ``h`` the half width
    of the band about zero that holds :data:`COVERAGE` of a new error drawn normal with the mean
    ``m`` and standard deviation ``s`` of the finite errors, ``s`` widened for the sample to
    ``s sqrt(1 + 1/n) t_n-1 / z`` (``t``, ``z`` the two-sided :data:`COVERAGE` quantiles of a
    Student t of n - 1 degrees of freedom and of a normal). Without a bias, ``sigma = s sqrt(1 + 1/n)
    t_n-1 / 2``: the prediction interval of a new error; a bias widens the band by about itself.
    ``n`` counts cycles with a finite error (the cylinders of one cycle are not independent draws);
    one cycle: :func:`calibrated_sigma`; none: ``(None, 0)``."""
    from scipy.optimize import brentq
    from scipy.special import ndtr, ndtri, stdtrit

    a = np.asarray(errors, dtype=np.float64)
    a = a.reshape(a.shape[0], -1) if a.ndim else a.reshape(1, 1)
    finite = np.isfinite(a)
    n = int(finite.any(axis=1).sum())
    if n < 2:
        return calibrated_sigma(a)
    x = a[finite]
    mean = float(np.mean(x))
    q = 0.5 + COVERAGE / 2.0
    sd = float(np.std(x, ddof=1)) * np.sqrt(1.0 + 1.0 / n) * float(stdtrit(n - 1, q) / ndtri(q)) if x.size > 1 else 0.0
    if sd == 0.0:
        return abs(mean) / BAND_SIGMAS, n

    def held(h: float) -> float:
        return float(ndtr((h - mean) / sd) - ndtr((-h - mean) / sd)) - COVERAGE

    return brentq(held, 0.0, abs(mean) + 10.0 * sd, xtol=1e-12 * (abs(mean) + sd)) / BAND_SIGMAS, n


def _stacked(parts: Sequence[CycleErrors], fig: str) -> np.ndarray:
    """The errors of figure ``fig`` of several recordings, one array (recordings of different cylinders:
    padded with NaN)."""
    rows = [e.reshape(e.shape[0], -1) for e in (figure_errors(p)[fig] for p in parts)]
    width = max(r.shape[1] for r in rows)
    return np.concatenate([np.pad(r, ((0, 0), (0, width - r.shape[1])), constant_values=np.nan) for r in rows])


def shrunk(sigmas: Sequence[float | None], cycles: Sequence[int]) -> list[float | None]:
    """Per-point sigmas (None: not known), each from ``cycles[i]`` validation cycles, drawn toward
    their geometric mean by the share of their spread that the sampling noise of so few cycles
    explains (an empirical-Bayes shrinkage of ``ln sigma^2``): ``ln s_i^2 -> L + (1 - B)(ln s_i^2 -
    L)``, ``L`` the mean of the ``ln s_i^2``, ``B = min(1, v_noise / v)``, ``v`` their variance
    across the points and ``v_noise`` the mean of ``trigamma(n_i / 2)``, the variance of the log of
    a chi-square of ``n_i`` degrees of freedom over ``n_i``. Points that truly differ keep their
    difference; differences of the size 10 cycles make by chance shrink away. Fewer than three
    positive sigmas (a spread across two points is too uncertain to shrink by, as for a
    James-Stein estimator): unchanged."""
    from scipy.special import polygamma

    idx = [i for i, v in enumerate(sigmas) if v is not None and v > 0 and cycles[i] > 0]
    out = list(sigmas)
    if len(idx) < 3:
        return out
    logs = np.log(np.array([float(sigmas[i]) ** 2 for i in idx]))  # type: ignore[arg-type]
    noise = float(np.mean([polygamma(1, cycles[i] / 2.0) for i in idx]))
    spread = float(np.var(logs, ddof=1))
    keep = 0.0 if spread <= noise else 1.0 - noise / spread
    mean = float(np.mean(logs))
    for i, v in zip(idx, mean + keep * (logs - mean), strict=True):
        out[i] = float(np.exp(v / 2.0))
    return out


def calibrate(per_method: Mapping[EstimatorKey, Sequence[CycleErrors] | CycleErrors],
              points: Sequence[tuple[float, float | None]] | None = None,
              gaps: Mapping[EstimatorKey, Sequence[Mapping[str, np.ndarray]]] | None = None) -> dict[str, Any]:
    """The ``provenance["uncertainty"]`` document of the validation errors of each method (its
    :class:`~crankpress.model.evaluate.CycleErrors`, one or one per recording):
    ``{"format": 2, "coverage": c, "methods": {label: {"pmax_pct": s, "theta_deg": s,
    "imep_pct": s, "cycles": n}}}``, the :func:`prediction_sigma` of all of them (a sigma None
    when that figure has no finite error). With ``points`` (the ``(speed_rpm, load_nm or None)``
    of each recording, two or more distinct) each method also has ``"points": [{"speed_rpm": s,
    "load_nm": l or null, "cycles": n, "pmax_pct": s, ...}, ...]``, each recording's own sigmas
    (:func:`prediction_sigma`, :func:`shrunk` across the points), and the document the scales of
    their distance (``speed_scale_rpm``, ``load_scale_nm``, :func:`crankpress.model.map_check.scales`),
    which :func:`point_sigma` interpolates with. ``gaps``: for a method on a prior, per recording
    its :func:`prior_gap` on the same cycles; their RMS is stored as ``"prior_gap": {figure: rms}``
    (of all, and of each point), what :func:`gap_sigma` takes as the gap the network is calibrated with."""
    from .estimator import label_of
    from .map_check import scales

    several = points is not None and len(points) >= 2
    methods: dict[str, dict[str, Any]] = {}
    for key, errs in per_method.items():
        parts = [errs] if not isinstance(errs, Sequence) else list(errs)
        entry: dict[str, Any] = {}
        cycles = 0
        for fig in FIGURES:
            entry[fig], n = prediction_sigma(_stacked(parts, fig))
            cycles = max(cycles, n)
        entry["cycles"] = cycles
        gap = None if gaps is None else gaps.get(key)
        if gap is not None:
            entry["prior_gap"] = {f: _rms([g[f] for g in gap]) for f in FIGURES}
        if several:
            assert points is not None and len(points) == len(parts)  # one point per recording
            rows = []
            for (speed, load), part in zip(points, parts, strict=True):
                row: dict[str, Any] = {"speed_rpm": float(speed), "load_nm": None if load is None else float(load),
                                       "cycles": 0}
                for fig in FIGURES:
                    row[fig], n = prediction_sigma(_stacked([part], fig))
                    row["cycles"] = max(row["cycles"], n)
                rows.append(row)
            if gap is not None:
                for row, g in zip(rows, gap, strict=True):
                    row["prior_gap"] = {f: _rms([g[f]]) for f in FIGURES}
            for fig in FIGURES:  # each point's own, drawn together by what chance explains of their spread
                for row, v in zip(rows, shrunk([r[fig] for r in rows], [r["cycles"] for r in rows]), strict=True):
                    row[fig] = v
            entry["points"] = rows
        methods[label_of(key)] = entry
    doc: dict[str, Any] = {"format": FORMAT, "coverage": COVERAGE, "methods": methods}
    if several:
        assert points is not None
        a, b = scales(points)
        doc["speed_scale_rpm"], doc["load_scale_nm"] = float(a), None if b is None else float(b)
    return doc


def calibrate_points(bundle: Bundle, sets: Sequence[CycleSet], indices: Sequence[np.ndarray]) -> dict[str, Any]:
    """:func:`calibrate` on the cycles ``indices[i]`` of ``sets[i]`` (the validation cycles; each
    recording closed loop over itself, as :func:`crankpress.model.workflow.evaluate` scores), with
    each recording's operating point (:func:`crankpress.model.map_check.point_of` of those cycles)."""
    from .map_check import point_of
    from .workflow import evaluate

    per: dict[EstimatorKey, list[CycleErrors]] = {}
    gaps: dict[EstimatorKey, list[dict[str, np.ndarray]]] = {}
    points = []
    for cs, index in zip(sets, indices, strict=True):
        if len(index) == 0:
            continue
        points.append(point_of(cs, index))
        for key, errs in evaluate(bundle, cs, index)[1].items():
            per.setdefault(key, []).append(errs)
            g = prior_gap(bundle, key, cs, errs, index)
            if g is not None:
                gaps.setdefault(key, []).append(g)
    return calibrate(per, points, gaps)


def _rms(arrays: Sequence[np.ndarray]) -> float | None:
    x = np.concatenate([np.asarray(a, dtype=np.float64).ravel() for a in arrays])
    x = x[np.isfinite(x)]
    return float(np.sqrt(np.mean(x * x))) if x.size else None


def prior_gap(bundle: Bundle, key: EstimatorKey, cs: CycleSet, errors: CycleErrors,
              index: np.ndarray | None = None) -> dict[str, np.ndarray] | None:
    """How far method ``key``'s figures of the cycles ``index`` of ``cs`` (all when None; ``errors``
    its :func:`crankpress.model.evaluate.cycle_errors` of them) lie from those of the prior it
    learned on: ``100 (P - P_prior) / P`` for Pmax and the net IMEP (% of the method's own), the
    difference of the angles (deg), per cycle and cylinder. Known from the kinematics alone (no
    measured pressure); None for a method without a prior."""
    from .workflow import Bundle as _Bundle
    from .workflow import evaluate

    prior = getattr(bundle.estimators.get(key), "prior", None)
    if prior is None:
        return None
    base = evaluate(_Bundle({prior.kind: prior}, bundle.inputs), cs, index)[1][prior.kind]

    def rel(a: np.ndarray | None, b: np.ndarray | None) -> np.ndarray:
        if a is None or b is None:
            return np.full(errors.pmax_pred_bar.shape, np.nan)
        with np.errstate(invalid="ignore", divide="ignore"):
            return 100.0 * (a - b) / a

    return {"pmax_pct": rel(errors.pmax_pred_bar, base.pmax_pred_bar),
            "theta_deg": errors.theta_pred_deg - base.theta_pred_deg,
            "imep_pct": rel(errors.imep_pred_bar, base.imep_pred_bar)}


def _number(doc: Mapping[str, Any], key: str, where: str, *, positive: bool = False) -> float:
    v = doc.get(key)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v) or v < 0 or (positive and v == 0):
        raise ValueError(f"{where}{key} must be a finite number >= 0{' (> 0)' if positive else ''}, got {v!r}; "
                         "train the model again")
    return float(v)


def sigma_of(provenance: Mapping[str, Any], label: str) -> dict[str, Any] | None:
    """The calibrated 1-sigmas of method ``label`` (``{"pmax_pct": s, ..., "cycles": n}``, and
    ``"points"`` with the document's ``"speed_scale_rpm"`` and ``"load_scale_nm"`` when it has the
    per-point sigmas) from a bundle's provenance; None for a model trained before the error bar
    was stored, or without that method. ValueError for a document that is not what ``train`` writes."""
    doc = provenance.get(UNCERTAINTY_KEY)
    if doc is None:
        return None
    if not isinstance(doc, Mapping) or doc.get("format") not in FORMATS_READ \
            or not isinstance(doc.get("methods"), Mapping):
        raise ValueError(f"provenance.{UNCERTAINTY_KEY} must be {{'format': {FORMAT}, 'methods': {{...}}}}, got "
                         f"{doc!r:.80}; train the model again")
    entry = doc["methods"].get(label)
    if entry is None:
        return None
    where = f"provenance.{UNCERTAINTY_KEY}.methods[{label!r}]."
    if not isinstance(entry, Mapping):
        raise ValueError(f"{where[:-1]} must be an object, got {entry!r:.40}; train the model again")
    out: dict[str, Any] = {f: (None if entry.get(f) is None else _number(entry, f, where)) for f in FIGURES}
    n = entry.get("cycles")
    if isinstance(n, bool) or not isinstance(n, int) or n < 0:
        raise ValueError(f"{where}cycles must be a count of cycles, got {n!r}; train the model again")
    out["cycles"] = n
    if entry.get("prior_gap") is not None:
        out["prior_gap"] = _gap_entry(entry["prior_gap"], f"{where}prior_gap.")
    rows = entry.get("points")
    if rows is not None:
        if not isinstance(rows, list) or not rows or not all(isinstance(r, Mapping) for r in rows):
            raise ValueError(f"{where}points must be a non-empty list of objects, got {rows!r:.60}; train the "
                             "model again")
        top = f"provenance.{UNCERTAINTY_KEY}."
        out["speed_scale_rpm"] = _number(doc, "speed_scale_rpm", top, positive=True)
        out["load_scale_nm"] = None if doc.get("load_scale_nm") is None else _number(doc, "load_scale_nm", top,
                                                                                       positive=True)
        points: list[dict[str, Any]] = []
        for i, r in enumerate(rows):
            at = f"{where}points[{i}]."
            load = None if r.get("load_nm") is None else _number(r, "load_nm", at)
            points.append({"speed_rpm": _number(r, "speed_rpm", at), "load_nm": load,
                           **{f: (None if r.get(f) is None else _number(r, f, at)) for f in FIGURES}})
            if r.get("prior_gap") is not None:
                points[-1]["prior_gap"] = _gap_entry(r["prior_gap"], f"{at}prior_gap.")
        out["points"] = points
    return out


def _gap_entry(doc: Any, where: str) -> dict[str, float | None]:
    if not isinstance(doc, Mapping):
        raise ValueError(f"{where[:-1]} must be an object of {', '.join(FIGURES)}, got {doc!r:.40}; train the "
                         "model again")
    return {f: (None if doc.get(f) is None else _number(doc, f, where)) for f in FIGURES}


def _weights(rows: Sequence[Mapping[str, Any]], a: float, b: float | None, s: np.ndarray,
             load_nm: float | None, snap: bool = True) -> np.ndarray:
    """Inverse-distance-squared weights (points, *s.shape) of the trained points ``rows`` at speeds
    ``s`` and load ``load_nm``; with ``snap``, 1 on a point the cycle lies on and 0 on the others."""
    d2 = []
    for r in rows:
        d = ((s - r["speed_rpm"]) / a) ** 2
        if b is not None and r["load_nm"] is not None and load_nm is not None:
            d = d + ((float(load_nm) - r["load_nm"]) / float(b)) ** 2
        d2.append(d)
    dist2 = np.stack(d2)
    exact = dist2 <= 1e-12
    inverse = 1.0 / np.maximum(dist2, 1e-12)
    return np.where(exact.any(axis=0), exact.astype(np.float64), inverse) if snap else inverse


def point_sigma(cal: Mapping[str, Any], speed_rpm: ArrayLike, load_nm: float | None) -> dict[str, np.ndarray]:
    """The cycle term of each figure at ``speed_rpm`` (a cycle's mean speed, or an array of them) and
    ``load_nm`` (None: not known) from a :func:`sigma_of` entry: with per-point sigmas, the
    inverse-distance-squared mean of their squares, ``sum w_i s_i^2 / sum w_i`` with
    ``w_i = 1 / d_i^2`` and ``d_i = sqrt(((s - s_i) / a)^2 + ((l - l_i) / b)^2)`` in the document's
    scales (the load term dropped where a load or ``b`` is None; at a trained point its own sigma;
    points without a sigma of that figure left out), so that it is each point's own at that point
    and moves smoothly between them; without, the pooled sigma everywhere. NaN where none is known."""
    s = np.asarray(speed_rpm, dtype=np.float64)
    rows = cal.get("points")
    if not rows:
        return {f: np.full(s.shape, np.nan if cal[f] is None else float(cal[f])) for f in FIGURES}
    w = _weights(rows, float(cal["speed_scale_rpm"]), cal["load_scale_nm"], s, load_nm)  # (points, ...)
    out = {}
    for f in FIGURES:
        known = np.array([r[f] is not None for r in rows])
        if not known.any():
            out[f] = np.full(s.shape, np.nan)
            continue
        var = np.array([0.0 if r[f] is None else float(r[f]) ** 2 for r in rows]).reshape((-1,) + (1,) * s.ndim)
        wk = w * known.reshape(var.shape)
        with np.errstate(invalid="ignore", divide="ignore"):
            out[f] = np.sqrt(np.sum(wk * var, axis=0) / np.sum(wk, axis=0))
        fallback = ~np.isfinite(out[f])  # only points without this figure at the asked one: the others'
        if fallback.any():
            far = _weights(rows, float(cal["speed_scale_rpm"]), cal["load_scale_nm"], s, load_nm, snap=False)
            wo = np.where(known.reshape(var.shape) & (far < 1e12), far, 0.0)
            out[f] = np.where(fallback, np.sqrt(np.sum(wo * var, axis=0) / np.sum(wo, axis=0)), out[f])
    return out


def map_sigma(map_doc: Mapping[str, Any] | None, speed_rpm: ArrayLike, load_nm: float | None) -> dict[str, np.ndarray]:
    """The map term of each figure at ``speed_rpm`` (a cycle's mean speed, or an array of them) and
    ``load_nm`` (the recording's; None: not known): ``per_distance[f] * d``, ``d`` the smallest
    distance ``sqrt(((s - s_i) / a)^2 + ((l - l_i) / b)^2)`` to a trained point ``(s_i, l_i)``
    of ``map_doc`` (``provenance["map_uncertainty"]``); the load term is left out where the
    document's ``load_scale_nm``, the point's load or ``load_nm`` is None. Between the two speeds
    ``[lo, hi]`` of a ``mode_floors`` entry (format 2) it is at least that entry's ``sigma[f]`` x
    ``4 (s - lo)(hi - s) / (hi - lo)^2`` (its value half-way, zero at the trained speeds), at any
    load. Zero without a document.

    Raises
    ------
    ValueError
        A document that is not ``{"format": 1 or 2, "points": [[speed_rpm, load_nm or null], ...],
        "speed_scale_rpm": a, "load_scale_nm": b or null, "per_distance": {figure: k}}`` (format 2:
        with ``"mode_floors": [{"speed_rpm": [lo, hi], "sigma": {figure: s}}, ...]``).
    """
    s = np.asarray(speed_rpm, dtype=np.float64)
    if map_doc is None:
        return {f: np.zeros(s.shape) for f in FIGURES}
    where = f"provenance.{MAP_KEY}."
    if not isinstance(map_doc, Mapping) or map_doc.get("format") not in MAP_FORMATS_READ:
        raise ValueError(f"{where}format must be one of {MAP_FORMATS_READ}, got {map_doc!r:.80}; run the map check "
                         "again")
    points = map_doc.get("points")
    if not isinstance(points, list) or not points or not all(isinstance(p, list) and len(p) == 2 for p in points):
        raise ValueError(f"{where}points must be a non-empty list of [speed_rpm, load_nm or null], got {points!r:.80}")
    a = _number(map_doc, "speed_scale_rpm", where, positive=True)
    b = None if map_doc.get("load_scale_nm") is None else _number(map_doc, "load_scale_nm", where, positive=True)
    per = map_doc.get("per_distance")
    if not isinstance(per, Mapping):
        raise ValueError(f"{where}per_distance must be an object of {', '.join(FIGURES)}, got {per!r:.80}")
    k = {f: _number(per, f, f"{where}per_distance.") for f in FIGURES}
    d = np.full(s.shape, np.inf)
    for i, (si, li) in enumerate(points):
        bad_load = li is not None and (isinstance(li, bool) or not isinstance(li, (int, float)))
        if isinstance(si, bool) or not isinstance(si, (int, float)) or bad_load:
            raise ValueError(f"{where}points[{i}] must be [speed_rpm, load_nm or null], got {[si, li]!r}")
        d2 = ((s - float(si)) / a) ** 2
        if b is not None and li is not None and load_nm is not None:
            d2 = d2 + ((float(load_nm) - float(li)) / b) ** 2
        d = np.minimum(d, np.sqrt(d2))
    out = {f: k[f] * d for f in FIGURES}
    floors = map_doc.get("mode_floors", []) if map_doc.get("format") == 2 else []
    if not isinstance(floors, list):
        raise ValueError(f"{where}mode_floors must be a list of {{'speed_rpm': [lo, hi], 'sigma': {{...}}}}, got "
                         f"{floors!r:.80}; run the map check again")
    for i, fl in enumerate(floors):
        at = f"{where}mode_floors[{i}]."
        span = fl.get("speed_rpm") if isinstance(fl, Mapping) else None
        if not isinstance(span, list) or len(span) != 2 or not all(
                isinstance(v, (int, float)) and not isinstance(v, bool) for v in span) or not span[0] < span[1]:
            raise ValueError(f"{at}speed_rpm must be [low, high] with low < high, got {span!r:.60}; run the map "
                             "check again")
        sig = fl.get("sigma")
        if not isinstance(sig, Mapping):
            raise ValueError(f"{at}sigma must be an object of {', '.join(FIGURES)}, got {sig!r:.60}")
        lo, hi = float(span[0]), float(span[1])
        shape = np.clip(4.0 * (s - lo) * (hi - s) / (hi - lo) ** 2, 0.0, None)
        for f in FIGURES:
            out[f] = np.maximum(out[f], _number(sig, f, f"{at}sigma.") * shape)
    return out


def cycle_sigma(provenance: Mapping[str, Any], label: str, speed_rpm: ArrayLike,
                load_nm: float | None) -> dict[str, np.ndarray] | None:
    """Per cycle (``speed_rpm``: its mean speed) the 1-sigma of each figure of method ``label``:
    ``sqrt(sigma_cycle^2 + sigma_map^2)`` (the cycle term :func:`point_sigma` of :func:`sigma_of`,
    :func:`map_sigma`; NaN for a figure the calibration has no sigma of); None when the model has
    no calibration."""
    cal = sigma_of(provenance, label)
    if cal is None:
        return None
    c = point_sigma(cal, speed_rpm, load_nm)
    m = map_sigma(provenance.get(MAP_KEY), speed_rpm, load_nm)
    return {f: np.sqrt(c[f] ** 2 + m[f] ** 2) for f in FIGURES}


def half_widths(sigma: Mapping[str, ArrayLike], pmax_pred_bar: ArrayLike,
                imep_pred_bar: ArrayLike) -> dict[str, np.ndarray]:
    """The :data:`BAND_SIGMAS` half widths, keyed by :data:`BAND_FIELDS`'s fields, of cycles
    (rows) and cylinders (columns): ``sigma`` per cycle (shape (n,) or scalars) in the units of
    :data:`FIGURES`, the relative ones applied to the reconstruction's Pmax and net IMEP (bar)."""
    pmax = np.asarray(pmax_pred_bar, dtype=np.float64)
    imep = np.asarray(imep_pred_bar, dtype=np.float64)

    def col(f: str) -> np.ndarray:
        v = np.asarray(sigma[f], dtype=np.float64)
        return v[:, None] if v.ndim == 1 else v

    return {BAND_FIELDS["pmax_pct"]: BAND_SIGMAS * col("pmax_pct") / 100.0 * np.abs(pmax),
            BAND_FIELDS["theta_deg"]: BAND_SIGMAS * col("theta_deg") * np.ones(pmax.shape),
            BAND_FIELDS["imep_pct"]: BAND_SIGMAS * col("imep_pct") / 100.0 * np.abs(imep)}


def gap_sigma(cal: Mapping[str, Any], gap: Mapping[str, np.ndarray], speed_rpm: ArrayLike,
              load_nm: float | None) -> dict[str, np.ndarray] | None:
    """The network's term, per cycle (rows of ``gap``) and cylinder: ``sqrt(max(g^2 - g_cal^2, 0))``,
    ``g`` the cycle's :func:`prior_gap` and ``g_cal`` the RMS gap on the validation cycles (a
    :func:`sigma_of` entry's ``prior_gap``; with per-point ones, their inverse-distance-squared mean
    of squares at the cycle's speed and load, as :func:`point_sigma`). Where the network departs
    from its prior more than it did where it was validated (an extrapolation of the network, which
    the validation cycles do not hold), that excess is added to its error bar; at a trained point
    it is about zero. None without a calibrated gap."""
    if cal.get("prior_gap") is None:
        return None
    s = np.asarray(speed_rpm, dtype=np.float64)
    rows = [r for r in cal.get("points") or () if r.get("prior_gap") is not None]
    out = {}
    for f in FIGURES:
        g = np.asarray(gap[f], dtype=np.float64)
        g = g.reshape(g.shape[0], -1)
        known = [r for r in rows if r["prior_gap"][f] is not None]
        if known:
            w = _weights(known, float(cal["speed_scale_rpm"]), cal["load_scale_nm"], s, load_nm)
            base2 = np.sum(w * np.array([r["prior_gap"][f] ** 2 for r in known])[:, None], axis=0) / np.sum(w, axis=0)
        else:
            v = cal["prior_gap"][f]
            base2 = np.full(s.shape, np.nan if v is None else v * v)
        with np.errstate(invalid="ignore"):
            out[f] = np.sqrt(np.maximum(g * g - base2[:, None], 0.0))
        out[f] = np.where(np.isfinite(out[f]), out[f], 0.0)  # no gap known: no term
    return out


def band_of(bundle: Bundle, key: EstimatorKey, cs: CycleSet, errors: CycleErrors) -> dict[str, np.ndarray] | None:
    """The 2-sigma half widths (:func:`half_widths`) of method ``key``'s reconstruction of ``cs``,
    whose per-cycle figures are ``errors`` (:func:`crankpress.model.evaluate.cycle_errors` of
    all of its cycles); None for a model without a calibration."""
    from .estimator import label_of
    from .multi import cycle_speed_rpm, recording_load_nm

    speed, load = cycle_speed_rpm(cs), recording_load_nm(cs)
    sigma = cycle_sigma(bundle.provenance, label_of(key), speed, load)
    if sigma is None:
        return None
    cal = sigma_of(bundle.provenance, label_of(key))
    gap = prior_gap(bundle, key, cs, errors) if cal is not None and cal.get("prior_gap") is not None else None
    net = None if gap is None or cal is None else gap_sigma(cal, gap, speed, load)
    if net is not None:
        sigma = {f: np.sqrt(np.asarray(sigma[f])[:, None] ** 2 + net[f] ** 2) for f in FIGURES}
    imep = errors.imep_pred_bar if errors.imep_pred_bar is not None else np.full(errors.pmax_pred_bar.shape, np.nan)
    return half_widths(sigma, errors.pmax_pred_bar, imep)


def coverage(errors: CycleErrors, half: Mapping[str, ArrayLike]) -> dict[str, float | None]:
    """Share of cycles and cylinders whose true figure lies inside the stated band, per figure of
    :data:`FIGURES`: ``|predicted - measured| <= half width`` (``half``: :func:`half_widths`),
    over the cells where both are finite; None for a figure with none."""
    pairs = {"pmax_pct": (errors.pmax_pred_bar - errors.pmax_meas_bar),
             "theta_deg": errors.theta_err_deg, "imep_pct": errors.imep_err_bar}
    out: dict[str, float | None] = {}
    for f, err in pairs.items():
        h = np.broadcast_to(np.asarray(half[BAND_FIELDS[f]], dtype=np.float64), err.shape)
        ok = np.isfinite(err) & np.isfinite(h)
        out[f] = float(np.mean(np.abs(err[ok]) <= h[ok])) if ok.any() else None
    return out


def wide_cycles(pmax_half_bar: ArrayLike, pmax_pred_bar: ArrayLike, limit_pct: float = MAX_BAND_PCT) -> np.ndarray:
    """Which cycles (rows) have a cylinder whose 2-sigma half width of Pmax is wider than
    ``limit_pct`` % of its reconstructed Pmax."""
    with np.errstate(invalid="ignore", divide="ignore"):
        pct = 100.0 * np.asarray(pmax_half_bar, dtype=np.float64) / np.abs(np.asarray(pmax_pred_bar, dtype=np.float64))
    return np.asarray((pct > limit_pct).any(axis=1) if pct.ndim == 2 else pct > limit_pct)
