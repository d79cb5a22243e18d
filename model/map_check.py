"""How far to trust a model between its trained points, and where to measure next.

From the recordings a model is trained on (each one operating point):

* **Leave one point out** (:func:`leave_one_point_out`): for each trained point the prior (the
  lagged inverse, :func:`crankpress.model.workflow.make_prior`) is fitted on the other points'
  training cycles and scored on that point's validation cycles, beside the prior fitted on
  every point and scored on the same cycles. The network is not refitted (minutes per fit;
  the prior takes under a second): the figures say how much the prior, on which the network
  learns its residual, misses a point it has not seen.
* **Where to measure next** (:func:`suggestions`): candidates half-way between neighbouring
  trained points (along speed at one load, along load at one speed), ranked by how much the
  crank's response to the firing pulses turns between the two (:func:`firing_response`): a
  driveline mode fixed in hertz is crossed where the firing frequency ``n_cyl / 2 x rpm / 60``
  meets it, and there the phase of the response turns by up to 180 deg, which a prior linear
  in speed cannot follow.
* **The map term of the error bar** (:func:`map_uncertainty`): ``sigma_map = per_distance x d``,
  ``d`` the scaled distance of a cycle's operating point to the nearest trained point,
  calibrated from the leave-one-point-out errors (:func:`extrapolation_factor`), with a floor
  between two trained speeds that straddle a driveline mode (:func:`mode_floors`).

:func:`map_check` computes all three as plain data for the model's provenance
(:data:`MAP_CHECK_KEY`, :data:`MAP_UNCERTAINTY_KEY`); :func:`map_check_lines` words them.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from .estimator import EstimatorKind

if TYPE_CHECKING:
    from ..process.dataset import CycleSet

#: Provenance key of the leave-one-point-out table and the suggestions.
MAP_CHECK_KEY = "map_check"
#: Provenance key of the map term of the error bar (the contract with the error bar).
MAP_UNCERTAINTY_KEY = "map_uncertainty"
#: Fewest trained points a leave-one-point-out estimate needs (two left to fit the prior on).
MIN_LOPO_POINTS = 3
#: The figures: key in the map term -> (key of :func:`crankpress.model.evaluate.summarise`, name, unit).
FIGURES = {"pmax_pct": ("pmax_err_pct", "Pmax", "%"), "theta_deg": ("theta_err_deg", "angle", "deg"),
           "imep_pct": ("imep_err_pct", "net IMEP", "%")}
def extrapolation_factor(distance: float, base: float) -> float:
    """How much larger a leave-one-point-out error is at a left-out point outside the others' hull (an
    extrapolation, as at every corner of a grid) than the interpolation error it stands for, per unit of
    distance: ``2 (base + distance) / base`` (4 on a 2 x 2 grid), from a Taylor expansion of an error
    ``f`` with curvature ``f''`` along the line of the points. A line through two points ``base`` apart
    misses ``f''/2 x (base + distance) x distance`` at ``distance`` beyond them; between them it misses
    ``f''/2 x x (base - x)``, ``f'' base^2 / 8`` at the middle, ``distance`` ``base / 2`` from each:
    per unit of distance ``f'' (base + distance) / 2`` against ``f'' base / 4``. Derived, no constant
    chosen on data; ``base`` <= 0: ValueError."""
    if base <= 0:
        raise ValueError(f"the base of an extrapolation must be positive, got {base}")
    return 2.0 * (base + distance) / base


#: A phase turn of the firing response between two neighbouring points beyond which a driveline
#: mode lies between them, deg (a mode turns it by up to 180 deg; without one it turns a few deg).
MODE_TURN_DEG = 30.0
#: The prior's bias half-way between two trained speeds with a driveline mode between them, per
#: radian of the firing response's turn between them: measured on the study's engine "c" (a
#: three-cylinder, mode 35 Hz, trained 1000/2000 rpm x 10/20 Nm, 54 % / 8.9 deg / 31 % at the
#: unseen 1500/15 after a turn of 101 deg), checked on another engine (docs/model.md, "Where to
#: measure next").
MODE_BIAS_PER_RAD = {"pmax_pct": 21.7, "theta_deg": 3.54, "imep_pct": 12.5}
#: Two points share a speed line when their speeds differ by less than this fraction.
SAME_SPEED = 0.03
#: How far (in units of the distance's scales) a point may lie outside the others' hull and count as inside.
HULL_TOLERANCE = 0.01
#: Two points share a load line when their loads differ by less than this many Nm.
SAME_LOAD_NM = 0.5


def point_of(cs: CycleSet, index: np.ndarray | None = None) -> tuple[float, float | None]:
    """``(speed_rpm, load_nm)`` of a recording: the mean of its cycles' speeds at ``index``
    (all when None or empty; :func:`crankpress.model.multi.cycle_speed_rpm`) and its test point's
    load (None when it does not say)."""
    from .multi import cycle_speed_rpm, recording_load_nm

    rpm = cycle_speed_rpm(cs)
    sel = rpm if index is None or not len(index) else rpm[index]
    return float(np.mean(sel)), recording_load_nm(cs)


def scales(points: Sequence[tuple[float, float | None]]) -> tuple[float, float | None]:
    """``(speed_scale_rpm, load_scale_nm)`` of the distance: the span of the trained speeds
    (their mean when they are all one), the span of the trained loads (None when a load is
    unknown or they are all one: the load terms are dropped)."""
    speeds = [s for s, _ in points]
    span = max(speeds) - min(speeds)
    a = span if span > SAME_SPEED * max(speeds) else float(np.mean(speeds))
    loads = [v for _, v in points]
    if any(v is None for v in loads):
        return a, None
    known = [float(v) for v in loads if v is not None]
    b = max(known) - min(known)
    return a, (b if b > SAME_LOAD_NM else None)


def distance(point: tuple[float, float | None], points: Sequence[tuple[float, float | None]], a: float,
             b: float | None) -> float:
    """Smallest scaled distance ``sqrt(((s - s_i) / a)^2 + ((l - l_i) / b)^2)`` of ``point`` to
    ``points`` (the load term dropped when ``b`` or a load is None)."""
    s, ld = point
    out = math.inf
    for si, li in points:
        d2 = ((s - si) / a) ** 2
        if b is not None and ld is not None and li is not None:
            d2 += ((ld - li) / b) ** 2
        out = min(out, math.sqrt(d2))
    return out


def _outside(point: tuple[float, float | None], points: Sequence[tuple[float, float | None]], a: float,
             b: float | None) -> bool:
    """``point`` lies outside the convex hull of ``points`` in the scaled (speed, load) plane (an
    extrapolation, as is every corner of a grid left out), or, without loads, outside their speeds."""
    from scipy.optimize import linprog

    def xy(p: tuple[float, float | None]) -> list[float]:
        return [p[0] / a] + ([] if b is None or p[1] is None else [float(p[1]) / b])

    if b is None or point[1] is None or any(p[1] is None for p in points):
        speeds = [p[0] for p in points]
        return bool(point[0] < min(speeds) * (1 - SAME_SPEED) or point[0] > max(speeds) * (1 + SAME_SPEED))
    # inside when |sum w_i p_i - point| <= HULL_TOLERANCE per coordinate with w_i >= 0, sum w_i = 1
    # (a feasible linear programme; the tolerance takes in the few rpm a measured speed is off its set point)
    corners, x = np.array([xy(p) for p in points]).T, np.array(xy(point))
    ub = np.vstack([corners, -corners])
    res = linprog(np.zeros(len(points)), A_ub=ub, b_ub=np.concatenate([x + HULL_TOLERANCE, HULL_TOLERANCE - x]),
                  A_eq=np.ones((1, len(points))), b_eq=np.ones(1), bounds=(0, None), method="highs")
    return not res.success


def fit_prior(sets: Sequence[CycleSet], parts: Sequence[Any], which: Sequence[int], inputs: Sequence[str],
              prior: EstimatorKind = EstimatorKind.LAGGED_INVERSE, driveline: Any = None,
              form: dict[str, Any] | None = None) -> Any:
    """The prior ``prior`` fitted on the training cycles (``parts[i].train``) of the recordings
    ``which``, its ridge level chosen on their validation cycles; ``driveline``: the identified
    driveline the model's prior decouples, ``form`` its other options
    (:func:`crankpress.model.workflow.make_prior`)."""
    from .workflow import input_arrays, make_prior

    est = make_prior(prior, inputs, float(sets[0].step_deg), driveline, form)

    def cat(attr: str, u: bool) -> np.ndarray:
        return np.concatenate([(input_arrays(sets[i], inputs) if u else sets[i].merged_bar)[getattr(parts[i], attr)]
                               for i in which])

    assert est is not None  # a prior, not None
    est.fit(cat("train", True), cat("train", False), cat("val", True), cat("val", False))
    return est


def score(est: Any, inputs: Sequence[str], cs: CycleSet, index: np.ndarray) -> dict[str, dict[str, float | None]]:
    """Bias, mean |error| and RMS of each :data:`FIGURES` figure of estimator ``est`` on the cycles
    ``index`` of ``cs`` (closed loop over the recording, scored as
    :func:`crankpress.model.workflow.evaluate` scores)."""
    from .workflow import Bundle, evaluate

    summaries, _ = evaluate(Bundle({est.kind: est}, tuple(inputs)), cs, index)
    s = summaries[est.kind]
    out = {}
    for key, (figure, _, _) in FIGURES.items():
        st = s[figure]
        out[key] = {"bias": _finite(st["mean"]), "mean_abs": _finite(st["mean_abs"]),
                    "rms": _finite(math.sqrt(st["mean"] ** 2 + (st["two_sigma"] / 2.0) ** 2))}
    return out


def _finite(v: float) -> float | None:
    return float(v) if math.isfinite(v) else None


def leave_one_point_out(sets: Sequence[CycleSet], parts: Sequence[Any], inputs: Sequence[str], names: Sequence[str],
                        prior: EstimatorKind = EstimatorKind.LAGGED_INVERSE, driveline: Any = None,
                        form: dict[str, Any] | None = None, full: Any = None) -> list[dict[str, Any]]:
    """Per trained point (three or more): the prior fitted on the others (decoupling ``driveline``,
    identified on all of them: not refitted, so slightly optimistic), scored on its
    validation cycles (``lopo``), the prior fitted on all (``full``, when the caller has fitted it
    already with :func:`fit_prior` on every trained point), scored on the same cycles (``all``),
    the point's scaled distance to the nearest other point and whether it lies outside their
    hull (``extrapolation``). Plain data, no timings: a model file is the same for the same data."""
    trained = [i for i, p in enumerate(parts) if len(p.train)]
    if len(trained) < MIN_LOPO_POINTS:
        raise ValueError(f"leave one point out needs {MIN_LOPO_POINTS} or more trained points, got {len(trained)}")
    pts = [point_of(sets[i], parts[i].train) for i in trained]
    a, b = scales(pts)
    if full is None:
        full = fit_prior(sets, parts, trained, inputs, prior, driveline, form)
    rows = []
    for n, i in enumerate(trained):
        others = [p for m, p in enumerate(pts) if m != n]
        est = fit_prior(sets, parts, [j for j in trained if j != i], inputs, prior, driveline, form)
        rows.append({"recording": names[i], "speed_rpm": pts[n][0], "load_nm": pts[n][1],
                     "cycles": int(len(parts[i].val)), "lopo": score(est, inputs, sets[i], parts[i].val),
                     "all": score(full, inputs, sets[i], parts[i].val), "distance": distance(pts[n], others, a, b),
                     "extrapolation": _outside(pts[n], others, a, b)})
    return rows


def lopo_per_distance(rows: Sequence[dict[str, Any]]) -> dict[str, float | None]:
    """Per figure, the map term's slope from the :func:`leave_one_point_out` rows: each left-out
    point gives the error its absence adds, ``sqrt(rms_lopo^2 - rms_all^2)`` on the same cycles
    (the all-points prior's RMS holds the cycle-to-cycle part and what the prior misses
    everywhere), divided by its distance to the nearest remaining point and, outside their
    hull, by :func:`extrapolation_factor` of that distance and of the base it extrapolates from
    (the nearest remaining point's distance to its own nearest other); the slope is the RMS of
    these ratios (None without rows)."""
    pts = [(float(r["speed_rpm"]), None if r["load_nm"] is None else float(r["load_nm"])) for r in rows]
    a, b = scales(pts) if pts else (1.0, None)
    factors = []
    for n, r in enumerate(rows):
        others = [p for m, p in enumerate(pts) if m != n]
        if not r["extrapolation"] or len(others) < 2:
            factors.append(1.0)
            continue
        near = min(others, key=lambda p: distance(p, [pts[n]], a, b))
        base = distance(near, [p for p in others if p is not near], a, b)
        factors.append(extrapolation_factor(float(r["distance"]), base) if base > 0 else 1.0)
    out: dict[str, float | None] = {}
    for key in FIGURES:
        ratios = []
        for r, factor in zip(rows, factors, strict=True):
            lo, al = r["lopo"][key]["rms"], r["all"][key]["rms"]
            if lo is None or al is None or r["distance"] <= 0:
                continue
            excess = math.sqrt(max(lo * lo - al * al, 0.0))
            ratios.append(excess / r["distance"] / factor)
        out[key] = float(math.sqrt(np.mean(np.square(ratios)))) if ratios else None
    return out


def mode_per_distance(suggested: Sequence[dict[str, Any]]) -> dict[str, float]:
    """Per figure, the map term's slope that a driveline mode between two trained points asks
    for (0 without one): :data:`MODE_BIAS_PER_RAD` x the response's turn between them, at the
    distance of their midpoint (``distance_mid`` of a :func:`suggestions` entry), the largest
    over the pairs with a mode."""
    out = {key: 0.0 for key in FIGURES}
    for sg in suggested:
        if sg["mode"] and sg.get("distance_mid"):
            for key in FIGURES:
                out[key] = max(out[key], MODE_BIAS_PER_RAD[key] * math.radians(sg["turn_deg"]) / sg["distance_mid"])
    return out


def mode_floors(suggested: Sequence[dict[str, Any]], rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """The floor of the map term between two trained speeds with a driveline mode between them
    (a :func:`suggestions` pair along speed with ``mode``), one entry per speed interval:
    ``{"speed_rpm": [low, high], "sigma": {figure: s}}``. How far off the prior is there depends on
    how close the mode lies to the asked speed and on how well a decoupled driveline follows it,
    which the trained points cannot tell (leave one point out on a grid keeps each speed trained at
    another load). So the band there is stated no narrower than the warning limit of ``predict``:
    Pmax's sigma is :data:`crankpress.model.uncertainty.MAX_BAND_PCT` / ``BAND_SIGMAS`` (a Pmax no
    better known than the cycle-to-cycle spread of a firing engine), the other figures' the same
    share of their own spread on the validation cycles (the RMS over ``rows``, the
    :func:`leave_one_point_out` rows, of the all-points prior's RMS, against Pmax's)."""
    from .uncertainty import BAND_SIGMAS, MAX_BAND_PCT

    def rms(key: str) -> float | None:
        v = [r["all"][key]["rms"] for r in rows if r["all"][key]["rms"] is not None]
        return float(math.sqrt(np.mean(np.square(v)))) if v else None

    spread = {key: rms(key) for key in FIGURES}
    pmax = MAX_BAND_PCT / BAND_SIGMAS
    ref = spread["pmax_pct"]
    sigma = {key: pmax if key == "pmax_pct" else (pmax * float(v) / ref if v is not None and ref else pmax)
             for key, v in spread.items()}
    out: list[dict[str, Any]] = []
    for sg in suggested:
        if sg["mode"] and sg["along"] == "speed" and sg.get("speeds_rpm"):
            span = sorted(float(v) for v in sg["speeds_rpm"])
            if not any(f["speed_rpm"] == span for f in out):
                out.append({"speed_rpm": span, "sigma": dict(sigma)})
    return out


def map_uncertainty(rows: Sequence[dict[str, Any]], points: Sequence[tuple[float, float | None]],
                    suggested: Sequence[dict[str, Any]] = (), decoupled: bool = False) -> dict[str, Any]:
    """The map term of the error bar (plain data, :data:`MAP_UNCERTAINTY_KEY`) of a model trained
    at ``points``, from its :func:`leave_one_point_out` ``rows`` and the pairs of :func:`suggestions`.

    ``sigma_map(f) = per_distance[f] x d``, ``d`` a cycle's :func:`distance` to the trained points
    with ``speed_scale_rpm`` and ``load_scale_nm``; ``per_distance`` is the larger of
    :func:`lopo_per_distance` and :func:`mode_per_distance` (a leave-one-point-out estimate does
    not see a mode between two trained speeds when each of them stays trained at another load;
    none when ``decoupled``, the prior decoupling an identified driveline); ``mode_floors`` the
    :func:`mode_floors` of the pairs with a mode, decoupled or not.
    """
    a, b = scales(points)
    lopo, mode = lopo_per_distance(rows), mode_per_distance(() if decoupled else suggested)
    # a number for every figure (the error bar reads one): a figure no left-out point scored has the mode's slope
    per_distance = {k: max(float(lopo[k] or 0.0), mode[k]) for k in FIGURES}
    return {"format": 2, "points": [[float(s), None if ld is None else float(ld)] for s, ld in points],
            "speed_scale_rpm": float(a), "load_scale_nm": None if b is None else float(b),
            "per_distance": per_distance, "mode_floors": mode_floors(suggested, rows)}


def firing_response(cs: CycleSet, index: np.ndarray | None = None) -> complex:
    """The crank's response to the firing pulses, (rad/s^2)/bar: the slope, over the cycles
    ``index`` (all when None), of the firing harmonic of the acceleration on that of the merged
    pressure (complex least squares about their means).

    The firing harmonic of an engine cycle (720 deg) is the number of cylinders; a driveline mode
    near the firing frequency turns the response's phase and changes its size. The slope over
    cycles follows the cycle-to-cycle variation of combustion only, so what repeats every cycle
    drops out: the reciprocating masses' torque, which shares the firing harmonic on an even
    cylinder count and would turn a plain ratio where it cancels the gas torque's. NaN with
    fewer than 3 cycles or no variation."""
    k = len(cs.engine_firing_tdc_deg)
    sel = np.arange(len(cs)) if index is None or not len(index) else np.asarray(index)
    acc = np.fft.rfft(cs.alpha_rad_s2[sel], axis=1)[:, k]
    p = np.fft.rfft(cs.merged_bar[sel], axis=1)[:, k]
    ok = np.isfinite(acc) & np.isfinite(p)
    if ok.sum() < 3:
        return complex("nan")
    a, q = acc[ok] - acc[ok].mean(), p[ok] - p[ok].mean()
    var = float(np.sum(np.abs(q) ** 2))
    return complex(np.sum(a * np.conj(q)) / var) if var > 0 else complex("nan")


def firing_hz(cs: CycleSet, speed_rpm: float) -> float:
    """The firing frequency at ``speed_rpm``, Hz: ``n_cyl / 2 x rpm / 60``."""
    return len(cs.engine_firing_tdc_deg) / 2.0 * speed_rpm / 60.0


def _lines(points: Sequence[tuple[float, float | None]]) -> list[tuple[int, int, str]]:
    """Neighbouring pairs ``(i, j, along)``: along speed at one load, along load at one speed."""
    pairs: list[tuple[int, int, str]] = []
    idx = range(len(points))
    for i in idx:
        same_load = [j for j in idx if _same_load(points[i][1], points[j][1]) and points[j][0] > points[i][0]
                     * (1 + SAME_SPEED)]
        if same_load:
            pairs.append((i, min(same_load, key=lambda j: points[j][0]), "speed"))
        li = points[i][1]
        if li is not None:
            same_speed = [j for j in idx if abs(points[j][0] - points[i][0]) < SAME_SPEED * points[i][0]
                          and points[j][1] is not None and float(points[j][1]) > li + SAME_LOAD_NM]  # type: ignore[arg-type]
            if same_speed:
                pairs.append((i, min(same_speed, key=lambda j: float(points[j][1])), "load"))  # type: ignore[arg-type]
    return pairs


def _same_load(a: float | None, b: float | None) -> bool:
    return (a is None and b is None) or (a is not None and b is not None and abs(a - b) < SAME_LOAD_NM)


def suggestions(sets: Sequence[CycleSet], parts: Sequence[Any], names: Sequence[str]) -> list[dict[str, Any]]:
    """Operating points where an added recording would help most, best first.

    Candidates lie half-way between neighbouring trained points (along speed at one load,
    along load at one speed). Each pair is ranked by how much the :func:`firing_response`
    turns between them: beyond :data:`MODE_TURN_DEG` a driveline mode lies between them (the
    firing frequency crosses it) and those pairs come first, by their turn; the others follow
    by how much the response's size changes (``|ln(H_j / H_i)|``). Each suggestion has
    ``speed_rpm``, ``load_nm``, ``between`` (the two recordings), ``turn_deg``, ``size_ratio``,
    ``firing_hz`` (at the two points), ``speeds_rpm`` (the two points' speeds), ``mode`` (a mode
    between them) and ``reason`` (words); ``held_out`` (the name) where a held-out recording lies at the
    suggested point (its reason then says to train on it).
    """
    from ..wording import span as span_text

    trained = [i for i, p in enumerate(parts) if len(p.train)]
    pts = [point_of(sets[i], parts[i].train) for i in trained]
    resp = [firing_response(sets[i], parts[i].train) for i in trained]
    a, b = scales(pts) if pts else (1.0, None)
    out: list[dict[str, Any]] = []
    for m, n, along in _lines(pts):
        hi, hj = resp[m], resp[n]
        if not (np.isfinite(hi) and np.isfinite(hj)) or hi == 0:
            continue
        ratio = hj / hi
        turn = abs(math.degrees(math.atan2(ratio.imag, ratio.real)))
        size = abs(ratio)
        (si, li), (sj, lj) = pts[m], pts[n]
        fi, fj = firing_hz(sets[trained[m]], si), firing_hz(sets[trained[n]], sj)
        speed = 50.0 * round((si + sj) / 100.0)
        load = None if li is None or lj is None else (li + lj) / 2.0
        mode = turn >= MODE_TURN_DEG
        span = f"{si:.0f} and {sj:.0f} rpm" + ("" if li is None else f" at {li:g} Nm") if along == "speed" \
            else f"{li:g} and {lj:g} Nm at {si:.0f} rpm"
        firing = span_text(min(fi, fj), max(fi, fj))  # one figure where both read the same (along the load)
        what = (f"the crank's response to the firing pulses turns by {turn:.0f} deg between {span} (firing "
                f"{firing} Hz): a driveline mode lies between them" if mode else
                f"the response to the firing pulses changes {size:.2f}x in size and turns {turn:.0f} deg between "
                f"{span} (firing {firing} Hz): no mode between them")
        out.append({"speed_rpm": speed, "load_nm": load, "between": [names[trained[m]], names[trained[n]]],
                    "along": along, "turn_deg": turn, "size_ratio": size, "firing_hz": [fi, fj], "mode": mode,
                    "distance_mid": distance(((si + sj) / 2.0, load), pts, a, b), "speeds_rpm": [si, sj],
                    "reason": what})
    def rank(r: dict[str, Any]) -> tuple[bool, float]:
        return not r["mode"], -float(r["turn_deg"]) if r["mode"] else -abs(math.log(float(r["size_ratio"])))

    out.sort(key=rank)
    held = [i for i, p in enumerate(parts) if not len(p.train)]  # a held-out recording validates, never trains
    for r in out:
        for i in held:
            hs, hl = point_of(sets[i], parts[i].val)
            same_load = r["load_nm"] is None or hl is None or abs(float(r["load_nm"]) - hl) < SAME_LOAD_NM
            if abs(hs - float(r["speed_rpm"])) < SAME_SPEED * hs and same_load:
                r["held_out"] = names[i]  # measured already: the advice is to train on it
                r["reason"] += (f"; the held-out recording {names[i]} lies there: train on it too (without "
                                "--holdout-point)")
                break
    return out


def too_few_note(n: int) -> str:
    """Why no leave-one-point-out estimate is given for ``n`` (< :data:`MIN_LOPO_POINTS`) trained points."""
    from ..wording import plural

    return (f"{plural(n, 'trained operating point')}: no interpolation error can be estimated (leave one point "
            f"out needs {MIN_LOPO_POINTS}); every other operating point is an extrapolation")


def map_check(sets: Sequence[CycleSet], parts: Sequence[Any], inputs: Sequence[str], names: Sequence[str],
              prior: EstimatorKind = EstimatorKind.LAGGED_INVERSE, driveline: Any = None,
              form: dict[str, Any] | None = None, lopo: list[dict[str, Any]] | None = None) -> dict[str, Any]:
    """The provenance entries of a model trained on the ``parts[i].train`` cycles of ``sets``:
    :data:`MAP_CHECK_KEY` (``lopo`` rows or None, ``note``, ``suggestions``, ``per_distance``) and,
    with :data:`MIN_LOPO_POINTS` or more trained points, :data:`MAP_UNCERTAINTY_KEY`. ``lopo``: the
    :func:`leave_one_point_out` rows of these arguments when the caller has them already (not checked).

    ``driveline``: the driveline the model's prior decouples (identified from the recordings);
    the left-out fits decouple it too, and the map term then has no mode slope
    (:func:`mode_per_distance` measures the error of a prior that does not model the mode)."""
    trained = [i for i, p in enumerate(parts) if len(p.train)]
    doc: dict[str, Any] = {"format": 1, "prior": prior.value, "lopo": None, "note": None}
    out: dict[str, Any] = {}
    from .workflow import make_prior

    try:
        make_prior(prior, inputs, float(sets[0].step_deg))
    except ValueError as exc:
        doc["note"] = f"no leave-one-point-out estimate: {exc}"
    if doc["note"] is None and len(trained) < MIN_LOPO_POINTS:
        doc["note"] = too_few_note(len(trained))
    elif doc["note"] is None:
        doc["lopo"] = lopo if lopo is not None else leave_one_point_out(sets, parts, inputs, names, prior,
                                                                        driveline, form)
    doc["suggestions"] = suggestions(sets, parts, names)
    if doc["lopo"]:
        rows = doc["lopo"]
        modes = () if driveline is not None else doc["suggestions"]
        out[MAP_UNCERTAINTY_KEY] = map_uncertainty(rows, [(r["speed_rpm"], r["load_nm"]) for r in rows],
                                                   doc["suggestions"], decoupled=driveline is not None)
        doc["per_distance"] = {"lopo": lopo_per_distance(rows), "mode": mode_per_distance(modes)}
        doc["driveline_decoupled"] = driveline is not None
    out[MAP_CHECK_KEY] = doc
    return out


def _num(v: float | None, digits: int) -> str:
    return "-" if v is None else f"{v:.{digits}f}"


def map_check_lines(doc: dict[str, Any] | None, n_suggestions: int = 3) -> list[str]:
    """The leave-one-point-out table and the suggestions of a :data:`MAP_CHECK_KEY` entry, as
    lines of at most 100 characters (:func:`crankpress.wording.fit`)."""
    from ..wording import fit

    if not isinstance(doc, dict):
        return ["map check: not stored (the model was trained by an older crankpress; retrain it to have it)"]
    lines = []
    rows = doc.get("lopo")
    if rows:
        lines.append(fit(f"leave one point out: the prior ({doc.get('prior')}) fitted on the other points, scored "
                         "on each point's validation cycles; beside it, fitted on all points (the network is not "
                         "refitted)"))
        head = f"{'point':<25} {'cycles':>6}  {'Pmax % |err| bias':>18}  {'angle deg |err| bias':>21}  " \
               f"{'IMEP % |err| bias':>18}"
        lines.append(head)
        for r in rows:
            where = f"{r['speed_rpm']:.0f} rpm" + ("" if r["load_nm"] is None else f" {r['load_nm']:g} Nm") \
                + (" (extrap.)" if r["extrapolation"] else "")
            for label, which in (("  left out", "lopo"), ("  all", "all")):
                cells = []
                for key, width in (("pmax_pct", 18), ("theta_deg", 21), ("imep_pct", 18)):
                    e = r[which][key]
                    digits = 2
                    cells.append(f"{_num(e['mean_abs'], digits):>{width - 8}} {_num(e['bias'], digits):>7}")
                name = where if which == "lopo" else ""
                lines.append(f"{(name or label.strip()):<25} {r['cycles'] if which == 'lopo' else '':>6}  "
                             + "  ".join(cells))
        lines.append(fit(f"  {len(rows)} refits of the prior; (extrap.): outside the hull of the other points, "
                         "an extrapolation"))
    if doc.get("note"):
        lines.append(fit(f"map check: {doc['note']}"))
    sugg = doc.get("suggestions") or []
    if sugg:
        lines.append("where to measure next:")
        for k, s in enumerate(sugg[:n_suggestions], 1):
            where = f"{s['speed_rpm']:.0f} rpm" + ("" if s["load_nm"] is None else f" {s['load_nm']:g} Nm")
            lines.append(fit(f"  {k}. {where}: {s['reason']}"))
    return lines
