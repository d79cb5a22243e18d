"""Training over several recordings (operating points) and the range a model is valid in.

Each processed recording is one operating point. Its cycles are split by the single-
recording rules (:meth:`crankpress.model.workflow.Split.sequential`); the training
cycles of all points are presented in interleaved blocks (point A block 1, point B block
1, ..., point A block 2, ...), the validation cycles of all points (and of a held-out
point, if any) choose the epoch. The trained speed and load range and the engine
description go into the bundle's provenance under :data:`VALIDITY_KEY`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from ..conventions import speed_over_angle_rpm
from ..wording import span
from .workflow import Bundle, EstimatorKey, Split, split_counts

if TYPE_CHECKING:
    from ..engine_description import EngineDescription
    from ..process.dataset import CycleSet
    from .evaluate import CycleErrors
    from .narx import Scaling

#: Provenance key of the validity range in a model bundle.
VALIDITY_KEY = "validity"
#: A cycle's mean speed may lie this fraction of the trained range's ends outside it
#: before it is flagged (cycle-to-cycle speed ripple of a trained point).
SPEED_MARGIN = 0.02
#: Same for the recording's load (test_point load_nm), as a fraction of the larger end, and
#: at least this many Nm.
LOAD_MARGIN = 0.05
LOAD_MARGIN_MIN_NM = 0.5


def load_margin_nm(loads_nm: Sequence[float]) -> float:
    """How far a recording's load may lie from trained loads ``loads_nm`` and count as theirs, Nm:
    :data:`LOAD_MARGIN` of the largest in size, at least :data:`LOAD_MARGIN_MIN_NM`."""
    return max(LOAD_MARGIN * max(abs(float(x)) for x in loads_nm), LOAD_MARGIN_MIN_NM)


def concat_cycle_sets(sets: Sequence[CycleSet], names: Sequence[str] | None = None) -> CycleSet:
    """One CycleSet holding the cycles of several (metadata of the first).

    Raises ValueError naming the recordings (``names``) when their cycles do not line up
    (samples per cycle, angle step, indicated cylinders).
    """
    from ..process.dataset import CycleSet

    names = list(names) if names is not None else [f"recording {i + 1}" for i in range(len(sets))]
    first = sets[0]
    for c, name in zip(sets[1:], names[1:], strict=True):
        if c.theta_deg.shape[1] != first.theta_deg.shape[1] or not math.isclose(c.step_deg, first.step_deg) \
                or tuple(c.cylinders) != tuple(first.cylinders):
            raise ValueError(f"{name}: {c.theta_deg.shape[1]} samples per cycle at {c.step_deg:g} deg, cylinders "
                             f"{list(c.cylinders)}; {names[0]} has {first.theta_deg.shape[1]} at "
                             f"{first.step_deg:g} deg, cylinders {list(first.cylinders)}: process every recording "
                             "of one model with the same angle step and the same indicated cylinders")

    def cat(name: str) -> np.ndarray:
        return np.concatenate([getattr(c, name) for c in sets])

    metrics = {k: np.concatenate([c.metrics[k] for c in sets]) for k in first.metrics}
    times = None if any(c.time_s is None for c in sets) else cat("time_s")
    return CycleSet(cat("cycles"), cat("theta_deg"), cat("omega_rad_s"), cat("alpha_rad_s2"), cat("merged_bar"),
                    cat("pressure_bar"), metrics, (), dict(first.metadata), times, tuple(first.cylinders))


def grid_scaling(u_train: np.ndarray, d_train: np.ndarray, inputs: Sequence[str], how: str = "mean") -> Scaling:
    """Scaling over several operating points: zero mean / unit std, except the velocity.

    Pooled over a grid of speeds, the velocity's standard deviation is the spread of the
    operating speeds itself (1000 and 2000 rpm: 52 rad/s, against a ripple of 1-4 rad/s),
    so unit-std scaling puts the trained speeds at -1 and +1 on each of its delay taps
    and the hidden units switch between them just where the unseen speeds lie. ``"mean"``
    scales it by the mean speed instead, ``(omega - mean) / mean`` (per unit: +-1/3 for
    1000 and 2000 rpm), which keeps the speed dependence in the near-linear range of the
    logistic; ``"std"`` is the plain :meth:`Scaling.fit`.
    """
    from .narx import Scaling

    sc = Scaling.fit(u_train, d_train)
    if how == "std" or "omega" not in inputs:
        return sc
    if how != "mean":
        raise ValueError(f"grid_velocity_scale must be 'mean' or 'std', got {how!r}")
    col = list(inputs).index("omega")
    scale = np.array(sc.input_scale, dtype=np.float64)
    scale[col] = abs(float(sc.input_offset[col])) or scale[col]
    return replace(sc, input_scale=scale)


def interleaved_blocks(train_per_point: Sequence[np.ndarray], block_cycles: int) -> np.ndarray:
    """Training indices of several points in interleaved blocks of ``block_cycles``.

    ``train_per_point``: one index array per point. Returns point A block 1, point B
    block 1, ..., point A block 2, ... (a point with fewer blocks drops out).
    """
    blocks = [[idx[b * block_cycles:(b + 1) * block_cycles] for b in range(math.ceil(len(idx) / block_cycles))]
              for idx in train_per_point]
    order = [bl[b] for b in range(max(map(len, blocks), default=0)) for bl in blocks if b < len(bl)]
    return np.concatenate(order) if order else np.zeros(0, dtype=int)


def consecutive_runs(cycles: np.ndarray, index: np.ndarray) -> list[np.ndarray]:
    """The runs of consecutive cycles among the cycles ``index`` (into a CycleSet of cycle numbers
    ``cycles``, e.g. one of :func:`concat_cycle_sets`), as index arrays into ``index``, each run in
    recording order.

    Cycle ``index[j]`` continues a run that ends at ``index[i]`` when it is the next cycle of the
    CycleSet (``index[j] == index[i] + 1``) with the next cycle number: blocks of one recording
    presented apart (:func:`interleaved_blocks`), or its training then validation cycles, join into
    one run; a dropped cycle or another recording starts a new one.
    """
    index = np.asarray(index, dtype=np.intp)
    cycles = np.asarray(cycles)
    where = {int(c): j for j, c in enumerate(index)}
    runs: list[list[int]] = []
    done = np.zeros(index.size, dtype=bool)
    for j in np.argsort(index, kind="stable"):
        if done[j]:
            continue
        run, k = [int(j)], int(index[j])
        while (k + 1) in where and k + 1 < cycles.size and cycles[k + 1] == cycles[k] + 1 and not done[where[k + 1]]:
            k += 1
            run.append(where[k])
        done[run] = True
        runs.append(run)
    return [np.asarray(r, dtype=np.intp) for r in runs]


@dataclass(frozen=True)
class MultiSplit:
    """Cycles of several recordings, concatenated, and how they are used.

    Attributes
    ----------
    cycles : CycleSet
        All recordings' cycles, in the order given.
    split : Split
        Indices into ``cycles``: interleaved training blocks, validation, unseen test.
    parts : list of Split
        Per recording, indices into that recording's own CycleSet.
    offsets : ndarray of int
        Index of each recording's first cycle in ``cycles``.
    holdout : int or None
        Index of the held-out recording (validation and test only).
    """

    cycles: CycleSet
    split: Split
    parts: list[Split]
    offsets: np.ndarray
    holdout: int | None


def multi_split(sets: Sequence[CycleSet], *, n_train: int | None, n_val: int | None, gap: int | None,
                block_cycles: int, holdout: int | None = None, names: Sequence[str] | None = None) -> MultiSplit:
    """Split every recording by :meth:`Split.choose` and concatenate them (``n_train``,
    ``n_val``, ``gap`` all None: each recording gets the split chosen for its own cycles).

    The held-out recording (index ``holdout``) trains on nothing: its first ``n_val``
    cycles join the validation cycles, those after ``gap`` more are its test cycles.
    """
    names = list(names) if names is not None else [f"recording {i + 1}" for i in range(len(sets))]
    parts: list[Split] = []
    train: list[np.ndarray] = []
    val: list[np.ndarray] = []
    test: list[np.ndarray] = []
    offsets: list[int] = []
    off = 0
    for i, (c, name) in enumerate(zip(sets, names, strict=True)):
        try:
            if i != holdout:
                part = Split.choose(len(c), n_train, n_val, gap)
            elif (n_train, n_val, gap) == (None, None, None):  # the chosen split's validation and gap, no training
                part = replace(Split.sequential(len(c), 0, *split_counts(len(c))[1:]), chosen=True)
            else:
                part = Split.choose(len(c), 0, n_val, gap)
        except ValueError as exc:
            raise ValueError(f"{name}: {exc}") from None
        parts.append(part)
        offsets.append(off)
        train.append(off + part.train)
        val.append(off + part.val)
        test.append(off + part.test)
        off += len(c)
    split = Split(interleaved_blocks([t for t in train if len(t)], block_cycles), np.concatenate(val),
                  np.concatenate(test))
    return MultiSplit(concat_cycle_sets(sets, names), split, parts, np.asarray(offsets), holdout)


# ---------------------------------------------------------------- validity range

def cycle_speed_rpm(cs: CycleSet) -> np.ndarray:
    """Crank speed of every cycle as revolutions per time, rpm (the harmonic mean of its omega
    over the cycle's equal angle steps)."""
    return np.asarray(speed_over_angle_rpm(cs.omega_rad_s, axis=1))


def recording_load_nm(cs: CycleSet) -> float | None:
    """The recording's load from its ``test_point`` metadata (None when it does not say)."""
    load = (cs.metadata.get("test_point") or {}).get("load_nm")
    return None if load is None else float(load)


def wheel_of(metadata: dict[str, Any]) -> dict[str, Any] | None:
    """The crank signal a recording was made with, as plain data: ``chain`` (``"encoder"``,
    ``"teeth"`` or ``"angle"``, from its ``source.kind``), ``ppr`` (an encoder's
    ``sensors.encoder.ppr``) and ``wheel`` (a tooth wheel's pattern, ``sensors.tooth_wheel.crank_wheel``)
    where the recording says; None when it says nothing of its crank signal."""
    from ..recording.info import RecordingKind

    def section(d: Any, key: str) -> dict[str, Any]:
        v = d.get(key) if isinstance(d, dict) else None
        return v if isinstance(v, dict) else {}

    out: dict[str, Any] = {}
    try:
        out["chain"] = RecordingKind(section(metadata, "source").get("kind")).chain
    except ValueError:
        pass
    sensors = section(metadata, "sensors")
    ppr = section(sensors, "encoder").get("ppr")
    if isinstance(ppr, int) and not isinstance(ppr, bool):
        out["ppr"] = ppr
    wheel = section(sensors, "tooth_wheel").get("crank_wheel")
    if isinstance(wheel, str) and wheel != "detected":
        out["wheel"] = wheel
    return out or None


def validity_range(sets: Sequence[CycleSet], train_parts: Sequence[np.ndarray],
                   engine: EngineDescription) -> dict[str, Any]:
    """Plain-data validity range of a model trained on the ``train_parts`` cycles of ``sets``.

    ``speed_rpm``: [min, max] of the training cycles' mean speeds; ``load_nm``: [min, max]
    of the training recordings' test-point loads, None when any of them does not say;
    ``engine``: the engine description's metadata it was trained with; ``wheel``: the crank
    signal of the training recordings (:func:`wheel_of`; None when they do not say or differ);
    ``crank_frame``: whether their kinematics were calibrated and, uncalibrated, where the index lies
    (:func:`crank_frame_of`; None when they do not say or differ); ``cylinders``: the indicated cylinders
    whose pressure the model learned (every training recording's, :func:`untrained_cylinders`).
    """
    speeds = np.concatenate([cycle_speed_rpm(c)[p] for c, p in zip(sets, train_parts, strict=True) if len(p)])
    loads = [recording_load_nm(c) for c, p in zip(sets, train_parts, strict=True) if len(p)]
    known = [v for v in loads if v is not None]
    wheels = [wheel_of(c.metadata) for c, p in zip(sets, train_parts, strict=True) if len(p)]
    frames = [crank_frame_of(c) for c, p in zip(sets, train_parts, strict=True) if len(p)]
    return {"speed_rpm": [float(speeds.min()), float(speeds.max())],
            "load_nm": None if len(known) != len(loads) else [min(known), max(known)],
            "engine": engine.to_metadata(),
            "wheel": wheels[0] if all(w == wheels[0] for w in wheels) else None,
            "crank_frame": frames[0] if all(_same_frame(f, frames[0]) for f in frames) else None,
            "cylinders": sorted({int(k) for c, p in zip(sets, train_parts, strict=True) if len(p)
                                 for k in c.cylinders}),
            "step_deg": float(sets[0].step_deg)}


def trained_step_deg(bundle: Bundle) -> float | None:
    """The angle step of the cycles a model was trained on, deg (its networks' delays and its baselines'
    columns are in samples of it): its validity range's ``step_deg``, or, for a model written before it was
    recorded there, its baselines' samples per cycle (the inverse models, the average cycle); None when it
    says neither."""
    v = bundle.provenance.get(VALIDITY_KEY) if isinstance(bundle.provenance, dict) else None
    if isinstance(v, dict) and isinstance(v.get("step_deg"), (int, float)) and not isinstance(v["step_deg"], bool):
        return float(v["step_deg"])
    from ..conventions import CYCLE_DEG

    for est in bundle.estimators.values():
        for part in (est, getattr(est, "prior", None)):
            spc = getattr(part, "samples_per_cycle", 0)
            mean = getattr(part, "mean_cycle_bar", None)
            n = int(spc) if isinstance(spc, int) and spc > 0 else (len(mean) if mean is not None else 0)
            if n > 0:
                return CYCLE_DEG / n
    return None


def grid_difference(bundle: Bundle, cs: CycleSet) -> str | None:
    """Why the model cannot reconstruct ``cs``: its cycles on another angle grid than the model's
    (:func:`trained_step_deg`), and what to do; None when they are on the model's grid or it does not say.
    Every estimator of a model works on its training grid (a network's delays are samples: RAGD alone on a
    recording processed with --step 3 was 47 % off in Pmax against 5.6 % on the 1 deg grid it was trained on)."""
    from ..conventions import CYCLE_DEG
    from ..process.dataset import pitch_note

    trained = trained_step_deg(bundle)
    if trained is None or abs(float(cs.step_deg) - trained) <= 1e-9 * trained:
        return None
    head = (f"the model works on cycles of {CYCLE_DEG / trained:.0f} samples ({trained:g} deg); this recording's "
            f"have {CYCLE_DEG / float(cs.step_deg):.0f} ({float(cs.step_deg):g} deg)")
    if pitch_note(cs) is not None:  # a tooth wheel's pitch: no --step gives the model's grid
        return (f"{head}, its tooth wheel's pitch (a crank signal other than the model's, whatever --step it is "
                "processed with): train a model on recordings of this crank wheel")
    return (f"{head}, another angle grid step: process the recording with the model's step (`crankpress process "
            f"--step {trained:g}`) or train a model on recordings of this step")


def trained_cylinders(provenance: dict[str, Any]) -> list[int] | None:
    """The indicated cylinders a model learned the pressure of: its validity range's ``cylinders``, or, for a
    model written before they were recorded there, its training recordings' ``indicated_cylinders`` (the
    provenance ``recording_indicated_cylinders``, of one recording or of each); None when it says neither."""
    v = provenance.get(VALIDITY_KEY)
    if isinstance(v, dict) and v.get("cylinders") is not None:
        return [int(c) for c in v["cylinders"]]
    entries = provenance.get("recordings") or [provenance]
    found = [e.get("recording_indicated_cylinders") for e in entries if isinstance(e, dict)
             and e.get("role") != "holdout"]
    lists = [f for f in found if isinstance(f, list)]
    if not found or len(lists) != len(found):
        return None
    return sorted({int(c) for f in lists for c in f})


def untrained_cylinders(provenance: dict[str, Any], cs: CycleSet) -> list[int]:
    """The indicated cylinders of ``cs`` that the model never learned (not indicated in its training
    recordings): its reconstruction of their cycles is what it learned for the merged trace there, no
    figure it was trained or validated on (a model of cylinder 1 alone was 80-95 % off on the others of a
    five-cylinder, docs/model.md). Empty when the model does not say (an older model, not checked)."""
    trained = trained_cylinders(provenance)
    if trained is None:
        return []
    return [int(c) for c in cs.cylinders if int(c) not in trained]


#: The words of :func:`untrained_text` that name it (``predict``'s warning adds no marker tail to it).
UNTRAINED_WARNING = "not indicated in the recordings the model was trained on"


def untrained_text(provenance: dict[str, Any], cs: CycleSet, *, band: bool = True) -> str | None:
    """One sentence on :func:`untrained_cylinders` (None when there are none); ``band``: say that their
    reconstruction has no error bar (``predict``), else that the tables score them (``evaluate``)."""
    missing = untrained_cylinders(provenance, cs)
    if not missing:
        return None
    trained = trained_cylinders(provenance) or []

    def cylinders(cs_: Sequence[int]) -> str:
        return ("cylinder " if len(cs_) == 1 else "cylinders ") + ", ".join(map(str, cs_))

    what = "and has no error bar" if band else "(the tables score them beside the trained ones)"
    return (f"{cylinders(missing)} of the recording {'was' if len(missing) == 1 else 'were'} {UNTRAINED_WARNING} "
            f"(it learned the pressure of {cylinders(trained)} only): its reconstruction of "
            f"{'it' if len(missing) == 1 else 'them'} is no trained figure {what}; train on recordings that "
            f"indicate {'it' if len(missing) == 1 else 'them'}")


#: Difference of the index-to-TDC angle beyond which an uncalibrated crank signal's mark (or tooth)
#: errors lie elsewhere in the cycle than where a model learned them, deg (half a degree mark).
CRANK_FRAME_TOLERANCE_DEG = 0.5


def crank_frame_of(cs: CycleSet) -> dict[str, Any] | None:
    """Where a recording's crank kinematics carry their crank signal's errors: ``calibrated``
    (:func:`~crankpress.process.dataset.crank_calibrated`) and ``index_deg``, the angle of the index
    (or of the wheel's reference tooth) after firing TDC, deg, by which an uncalibrated signal's
    mark errors sit in the cycle (:func:`~crankpress.engine_description.index_angle_deg`); None
    when the recording does not say whether it was calibrated."""
    from ..engine_description import index_angle_deg
    from ..process.dataset import crank_calibrated

    calibrated = crank_calibrated(cs.metadata)
    if calibrated is None:
        return None
    return {"calibrated": calibrated,
            "index_deg": index_angle_deg(cs.engine.tdc_offset_deg, cs.engine.cylinder_tdc_offset_deg)}


def _same_frame(a: dict[str, Any] | None, b: dict[str, Any] | None) -> bool:
    """Two :func:`crank_frame_of` that carry the same crank-signal errors (None: only with None)."""
    if a is None or b is None:
        return a is b
    # the errors repeat every revolution: the index angles compared modulo 360 deg
    shift = abs((float(a["index_deg"]) - float(b["index_deg"]) + 180.0) % 360.0 - 180.0)
    return a["calibrated"] == b["calibrated"] and (a["calibrated"] or shift <= CRANK_FRAME_TOLERANCE_DEG)


def crank_frame_difference(validity: dict[str, Any] | None, cs: CycleSet) -> str | None:
    """Why the crank kinematics of ``cs`` carry other crank-signal errors than those a model was
    trained on (its validity's ``crank_frame``, :func:`crank_frame_of`): one processed with a
    calibration and the other without, or both without and the index elsewhere in the cycle (the
    errors of the marks then lie at other angles). None when they agree or either does not say."""
    trained = (validity or {}).get("crank_frame")
    frame = crank_frame_of(cs)
    if not trained or frame is None or _same_frame(trained, frame):
        return None
    if trained["calibrated"] and not frame["calibrated"]:
        return ("its crank kinematics are uncalibrated (processed without --encoder or --tooth-calibration) and "
                "the model's training recordings were calibrated: they carry the crank signal's mark errors the "
                "model never saw; process the recording with the training's calibration")
    if frame["calibrated"] and not trained["calibrated"]:
        return ("its crank kinematics are calibrated and the model's training recordings were not: the model "
                "learned the crank signal's mark errors, which these lack; retrain on recordings processed with "
                "the calibration (process --encoder or --tooth-calibration)")
    return (f"its crank kinematics are uncalibrated, as the model's training recordings, but its index lies "
            f"{frame['index_deg']:g} deg after firing TDC (trained {trained['index_deg']:g} deg): the mark errors "
            "the model learned lie elsewhere in the cycle; calibrate the crank signal (`crankpress calibrate`) and "
            "process the training recordings and this one with it")


#: Relative difference of a length (bore, stroke, con-rod) or of the compression ratio beyond
#: which a recording's engine is another than the model's: a hand-typed description of the same
#: engine rounds to 0.1 mm of ~80 mm (0.1 %) and states the compression ratio to 0.1 (1 % of
#: 10), while engines of one family differ by 3 % or more (a 79 and an 82 mm bore).
ENGINE_TOLERANCE = 0.01
#: Difference of a firing TDC beyond which the firing order differs, deg (nominal TDCs are
#: multiples of 720 / cylinders apart; the per-cylinder corrections are not part of the order).
FIRING_TDC_TOLERANCE_DEG = 1.0
_GEOMETRY = (("bore_m", "bore", 1000.0, "mm"), ("stroke_m", "stroke", 1000.0, "mm"),
             ("conrod_m", "con-rod", 1000.0, "mm"), ("compression_ratio", "compression ratio", 1.0, ""))


def engine_differences(validity: dict[str, Any] | None, cs: CycleSet) -> list[str]:
    """What differs between the engine and crank signal a model was trained on (its
    validity's ``engine`` and ``wheel``) and those of ``cs``: bore, stroke, con-rod and
    compression ratio beyond :data:`ENGINE_TOLERANCE`, the cylinder count, the firing order
    (nominal firing TDCs, :data:`FIRING_TDC_TOLERANCE_DEG`), the crank signal's chain, encoder
    ppr and wheel pattern. Neither TDC offsets nor names are compared (they differ between
    installations of one engine). One phrase per difference, e.g. ``bore 82.0 mm (trained
    79.0 mm)``; empty when nothing differs or the model does not say."""
    from ..engine_description import EngineDescription

    if not validity:
        return []
    out: list[str] = []
    if validity.get("engine"):
        trained = EngineDescription.from_metadata(validity["engine"], "the model's training engine").geometry
        g = cs.engine.geometry
        for key, what, factor, unit in _GEOMETRY:
            a, b = float(getattr(g, key)), float(getattr(trained, key))
            if abs(a - b) > ENGINE_TOLERANCE * abs(b):
                out.append(f"{what} {a * factor:.4g}{' ' + unit if unit else ''} (trained {b * factor:.4g}"
                           f"{' ' + unit if unit else ''})")
        if g.n_cylinders != trained.n_cylinders:
            out.append(f"{g.n_cylinders} cylinders (trained {trained.n_cylinders})")
        elif np.max(np.abs(np.subtract(g.firing_tdc_deg, trained.firing_tdc_deg))) > FIRING_TDC_TOLERANCE_DEG:
            out.append(f"firing TDCs {[round(float(t), 1) for t in g.firing_tdc_deg]} deg (trained "
                       f"{[round(float(t), 1) for t in trained.firing_tdc_deg]} deg)")
    trained_wheel, wheel = validity.get("wheel"), wheel_of(cs.metadata)
    if trained_wheel and wheel:
        for key, what in (("chain", "crank signal"), ("ppr", "encoder ppr"), ("wheel", "tooth wheel")):
            if key in trained_wheel and key in wheel and trained_wheel[key] != wheel[key]:
                out.append(f"{what} {wheel[key]} (trained {trained_wheel[key]})")
    return out


def unchecked_note(validity: dict[str, Any] | None) -> str | None:
    """A note when a model records nothing of its training engine or crank signal (written
    before crankpress stored them): that part is not checked. None when both are recorded."""
    missing = [what for key, what in (("engine", "engine"), ("wheel", "crank signal"))
               if not validity or key not in validity]
    if not missing:
        return None
    return (f"the model records no training {' or '.join(missing)} (written by an older crankpress): "
            "whether the recording's is the same is not checked")


def outside_range(validity: dict[str, Any] | None, cs: CycleSet) -> tuple[np.ndarray, list[str]]:
    """Which cycles of ``cs`` lie outside a model's validity range, and why.

    Returns ``(flags, reasons)``: a boolean per cycle (its mean speed outside the trained
    speed range by more than :data:`SPEED_MARGIN`, or the recording's load outside the
    trained load range, or its engine or crank signal another than the trained one,
    :func:`engine_differences`, or its kinematics carrying other crank-signal errors,
    :func:`crank_frame_difference`), and one sentence per reason. No range (an older model): no flags.
    """
    flags = np.zeros(len(cs), dtype=bool)
    reasons: list[str] = []
    if not validity:
        return flags, reasons
    lo, hi = validity["speed_rpm"]  # checked by validity_of
    rpm = cycle_speed_rpm(cs)
    bad = (rpm < lo * (1.0 - SPEED_MARGIN)) | (rpm > hi * (1.0 + SPEED_MARGIN))
    if bad.any():
        trained_rpm = f"speed {lo:.0f} rpm" if span(lo, hi) == f"{lo:.0f}" else f"speed range {span(lo, hi)} rpm"
        verb = "lies" if int(bad.sum()) == 1 else "lie"
        reasons.append(f"{int(bad.sum())} of {len(cs)} cycles (mean speed {span(rpm[bad].min(), rpm[bad].max())} "
                       f"rpm) {verb} outside the trained {trained_rpm}")
        flags |= bad
    load, known = recording_load_nm(cs), validity.get("load_nm")
    if load is not None and known:
        margin = load_margin_nm(known)
        if load < known[0] - margin or load > known[1] + margin:
            trained = (f"load {known[0]:g} Nm" if known[0] == known[1] else
                       f"load range {known[0]:g}-{known[1]:g} Nm")
            reasons.append(f"its load {load:g} Nm lies outside the trained {trained}")
            flags[:] = True
    diffs = engine_differences(validity, cs)
    if diffs:
        reasons.append(f"its engine is not the one the model was trained on: {', '.join(diffs)}")
        flags[:] = True
    frame = crank_frame_difference(validity, cs)
    if frame is not None:
        reasons.append(frame)
        flags[:] = True
    return flags, reasons


def _pair(v: object) -> bool:
    return (isinstance(v, (list, tuple)) and len(v) == 2
            and all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in v)
            and v[0] <= v[1])


def validity_of(bundle: Bundle) -> dict[str, Any] | None:
    """The bundle's validity range (None for models trained before it was recorded).

    Raises ValueError when it is there but not what :func:`validity_range` writes (a
    damaged or hand-edited model file), naming what is wrong.
    """
    v = bundle.provenance.get(VALIDITY_KEY) if isinstance(bundle.provenance, dict) else None
    if not v:
        return None
    what = (f"the model's provenance '{VALIDITY_KEY}' is not what `crankpress train` writes "
            "({}); retrain, or remove the entry to use the model without a validity range")
    if not isinstance(v, dict):
        raise ValueError(what.format(f"a {type(v).__name__}, not a table"))
    if not _pair(v.get("speed_rpm")):
        raise ValueError(what.format(f"speed_rpm = {v.get('speed_rpm')!r}, expected [min, max] in rpm"))
    if v.get("load_nm") is not None and not _pair(v["load_nm"]):
        raise ValueError(what.format(f"load_nm = {v['load_nm']!r}, expected [min, max] in Nm or null"))
    if v.get("engine") is not None:
        from ..engine_description import EngineDescription

        try:
            EngineDescription.from_metadata(v["engine"], f"the model's provenance '{VALIDITY_KEY}'")
        except ValueError as exc:
            raise ValueError(what.format(f"engine: {exc}")) from None
    frame = v.get("crank_frame")
    if frame is not None and not (isinstance(frame, dict) and isinstance(frame.get("calibrated"), bool)
                                  and isinstance(frame.get("index_deg"), (int, float))
                                  and not isinstance(frame.get("index_deg"), bool)
                                  and math.isfinite(frame["index_deg"])):
        raise ValueError(what.format(f"crank_frame = {frame!r}, expected an object such as {{\"calibrated\": "
                                     "false, \"index_deg\": 0.0}} or null"))
    step = v.get("step_deg")
    if step is not None and not (isinstance(step, (int, float)) and not isinstance(step, bool)
                                 and math.isfinite(step) and step > 0):
        raise ValueError(what.format(f"step_deg = {step!r}, expected the trained grid's angle step in deg, or null"))
    cyl = v.get("cylinders")
    if cyl is not None and not (isinstance(cyl, list) and cyl and all(isinstance(c, int) and not isinstance(c, bool)
                                                                        and c >= 1 for c in cyl)):
        raise ValueError(what.format(f"cylinders = {cyl!r}, expected the trained cylinders, e.g. [1, 2, 3], or null"))
    wheel = v.get("wheel")
    if wheel is not None and (not isinstance(wheel, dict)
                              or not all(isinstance(x, (str, int)) for x in wheel.values())):
        raise ValueError(what.format(f"wheel = {wheel!r}, expected an object such as {{\"chain\": \"encoder\", "
                                     "\"ppr\": 360}} or null"))
    return v


# ---------------------------------------------------------------- scoring per point

def pooled_errors(per_cycle_list: Sequence[CycleErrors]) -> CycleErrors:
    """One :class:`~crankpress.model.evaluate.CycleErrors` of several (same cylinder columns)."""
    from dataclasses import fields

    from .evaluate import CycleErrors

    return CycleErrors(*(np.concatenate([getattr(e, f.name) for e in per_cycle_list])
                         for f in fields(CycleErrors)))


def evaluate_points(bundle: Bundle, sets: Sequence[CycleSet], indices: Sequence[np.ndarray]
                    ) -> tuple[list[dict[EstimatorKey, dict[str, Any]]], dict[EstimatorKey, dict[str, Any]] | None]:
    """Summaries per recording (its cycles at ``indices[i]``, closed loop over that recording
    alone) and of all scored cycles pooled (None when the recordings indicate different
    cylinders).

    Returns ``(per_point, pooled)``: a list of method -> :func:`summarise` dicts, one per
    recording, and one such dict.
    """
    from .evaluate import summarise
    from .workflow import evaluate

    per_point: list[dict[EstimatorKey, dict[str, Any]]] = []
    errors: list[dict[EstimatorKey, CycleErrors]] = []
    for cs, index in zip(sets, indices, strict=True):
        summ, per_cycle = evaluate(bundle, cs, index)
        per_point.append(summ)
        errors.append(per_cycle)
    widths = {e[next(iter(e))].pmax_meas_bar.shape[1] for e in errors}
    if len(sets) < 2 or len(widths) != 1:
        return per_point, (per_point[0] if len(sets) == 1 else None)
    pooled = {m: summarise(pooled_errors([e[m] for e in errors])) for m in errors[0]}
    return per_point, pooled
