"""Processed recordings as numpy arrays per engine cycle: what the model stage consumes.

A :class:`CycleSet` holds, for every complete engine cycle, the kinematics and the
pressures on the same crank-angle window (convention frame, from the firing TDC of
cylinder 1 minus half a firing interval, :func:`crankpress.conventions.cycle_start_deg`:
-120 .. 600 deg for three cylinders, -90 .. 630 for four), so that cycle ``i`` of every
array lines up sample for sample. Pressures and metrics have one column per *indicated*
cylinder (:attr:`CycleSet.cylinders`); cylinders without a pressure channel are absent.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from ..conventions import owner_window_deg
from ..engine_description import EngineDescription
from ..recording import blocks as B
from .calibration import UNCALIBRATED_PREFIX
from .metrics import COMBUSTION_FIELDS, FigureStatistics, figure_statistics

METRIC_FIELDS = ("pmax_bar", "theta_pmax_deg", "imep_net_bar", "imep_gross_bar", "pmep_bar",
                 "mfb10_deg", "mfb50_deg", "mfb90_deg", *COMBUSTION_FIELDS)


@dataclass(frozen=True)
class CycleSet:
    """Angle-domain data of a processed recording, one row per engine cycle.

    Attributes
    ----------
    cycles : ndarray of int (n,)
        Engine cycle numbers.
    theta_deg : ndarray (n, N)
        Convention-frame crank angle of every sample.
    omega_rad_s, alpha_rad_s2 : ndarray (n, N)
        Calibrated, order-filtered crank speed and acceleration.
    merged_bar : ndarray (n, N)
        The merged pressure trace: at each angle the indicated cylinder whose firing TDC is
        nearest (with every cylinder indicated, the firing cylinder around each firing TDC).
    pressure_bar : ndarray (n, N, n_indicated)
        Pegged absolute pressure of every indicated cylinder (columns: :attr:`cylinders`).
    metrics : dict of str -> ndarray (n, n_indicated)
        Per-cycle figures (``pmax_bar``, ``theta_pmax_deg``, ``imep_net_bar`` ...), NaN
        where a cylinder's cycle was skipped.
    cylinders : tuple of int
        Engine cylinder (1-based) of each pressure / metrics column.
    dropped : tuple of (cycle, reason)
        Cycles left out and why.
    time_s : ndarray (n,)
        Time of each cycle's first sample, s since the recording's trigger.
    metadata : dict
        Metadata sections of the recording (engine, test point, provenance ...).
    engine : EngineDescription
        The recording's engine (its ``engine`` metadata, else the built-in defaults), parsed
        once when the set is built.
    """

    cycles: np.ndarray
    theta_deg: np.ndarray
    omega_rad_s: np.ndarray
    alpha_rad_s2: np.ndarray
    merged_bar: np.ndarray
    pressure_bar: np.ndarray
    metrics: dict
    dropped: tuple = ()
    metadata: dict = field(default_factory=dict)
    time_s: np.ndarray | None = None  # (n,) time of each cycle's first sample, s since the trigger
    cylinders: tuple = ()
    engine: EngineDescription = None  # type: ignore[assignment]  # None: parsed from the metadata in __post_init__

    def __post_init__(self) -> None:
        if self.engine is None:
            from ..recording.info import RecordingInfo

            object.__setattr__(self, "engine", RecordingInfo.from_metadata(self.metadata).engine)
        if not self.cylinders:  # older files: every cylinder
            object.__setattr__(self, "cylinders", tuple(range(1, self.pressure_bar.shape[-1] + 1)))

    @property
    def engine_firing_tdc_deg(self) -> tuple:
        """Firing TDC of every cylinder of the engine, deg (from the metadata: the engine's
        firing TDCs with their per-cylinder corrections)."""
        return tuple(self.engine.corrected_geometry().firing_tdc_deg)

    @property
    def firing_tdc_deg(self) -> tuple:
        """Firing TDC of each indicated cylinder (the columns), deg."""
        tdc = self.engine_firing_tdc_deg
        return tuple(tdc[c - 1] for c in self.cylinders)

    @property
    def owner_window_deg(self) -> float:
        """Width of the window centred on each cylinder's firing TDC that lies in its own pressure in the
        merged trace (with every cylinder indicated), deg: the smallest firing interval
        (:func:`crankpress.conventions.owner_window_deg`; 720 / n for evenly firing cylinders)."""
        return owner_window_deg(self.engine_firing_tdc_deg)

    @property
    def mean_firing_interval_deg(self) -> float:
        """``720 / n``, deg: the period of the phase inputs (:meth:`firing_phase_sin`)."""
        return 720.0 / len(self.engine_firing_tdc_deg)

    def __len__(self) -> int:
        return int(self.cycles.shape[0])

    @property
    def step_deg(self) -> float:
        return float(self.theta_deg[0, 1] - self.theta_deg[0, 0])

    def statistics(self, cylinder: int | None = None) -> dict[str, FigureStatistics]:
        """COV, LNV, mean and standard deviation of every figure of :attr:`metrics` over the cycles
        (:func:`~crankpress.process.metrics.figure_statistics`), of one engine ``cylinder`` or of all."""
        cols = slice(None) if cylinder is None else [self.cylinders.index(cylinder)]
        return {f: figure_statistics(f, v[:, cols]) for f, v in self.metrics.items()}

    def with_engine(self, engine: EngineDescription, note: str) -> CycleSet:
        """The same cycles described by another engine (e.g. an ``--engine`` file): its
        ``engine`` metadata replaced and ``note`` as the provenance of the engine."""
        prov = {**self.metadata.get("provenance", {}), "engine": note}
        return replace(self, metadata={**self.metadata, "engine": engine.to_metadata(with_source=True),
                                                       "provenance": prov},
                       engine=engine)

    def firing_local_deg(self) -> np.ndarray:
        """Crank angle of every sample from the nearest firing TDC of any cylinder of the engine,
        deg, in ``[-w/2, w/2)`` with ``w`` = :attr:`mean_firing_interval_deg` when the cylinders fire
        evenly (within half the longer interval around a firing TDC otherwise); shape (n, N). Where in
        its firing interval a sample lies: known from the encoder, independent of the pressure."""
        tdc = np.asarray(self.engine_firing_tdc_deg, dtype=np.float64)
        d = (self.theta_deg[..., None] - tdc + 360.0) % 720.0 - 360.0  # (n, N, n_cyl) in [-360, 360)
        return np.take_along_axis(d, np.abs(d).argmin(axis=-1)[..., None], axis=-1)[..., 0]

    def firing_phase_sin(self) -> np.ndarray:
        """``sin(2 pi local / w)`` of :meth:`firing_local_deg`, (n, N): a network input that says
        where in the firing interval a sample lies (0 at each firing TDC, periodic in
        w = :attr:`mean_firing_interval_deg`)."""
        return np.sin(2.0 * np.pi * self.firing_local_deg() / self.mean_firing_interval_deg)

    def firing_phase_cos(self) -> np.ndarray:
        """``cos(2 pi local / w)`` of :meth:`firing_local_deg`, (n, N): 1 at each firing TDC."""
        return np.cos(2.0 * np.pi * self.firing_local_deg() / self.mean_firing_interval_deg)

    def synthesised_alpha_rad_s2(self, inertia_kg_m2: float | None = None) -> np.ndarray:
        """Crank acceleration synthesised from the measured pressures (docs/method.md 5), (n, N),
        with the recording's engine (geometry, corrected firing TDCs, crankcase pressure)."""
        from .synthesis import inertia_from_metadata, synthesised_acceleration_rad_s2

        engine = self.engine
        geo = engine.corrected_geometry()
        if tuple(self.cylinders) != tuple(range(1, geo.n_cylinders + 1)):
            raise ValueError(f"the synthesised acceleration needs the pressure of every cylinder 1..{geo.n_cylinders}; "
                             f"this recording indicates cylinders {list(self.cylinders)} only: use the measured "
                             f"acceleration (inputs alpha, omega) instead")
        inertia = inertia_kg_m2 or inertia_from_metadata(self.metadata)
        return np.stack([synthesised_acceleration_rad_s2(self.theta_deg[i], self.pressure_bar[i], geo, inertia,
                                                         engine.crankcase_pressure_bar)
                         for i in range(len(self))]) if len(self) else np.zeros((0, self.theta_deg.shape[1]))


def cycle_set(derived_blocks: Iterable[object], metadata: dict | None = None,
              engine: EngineDescription | None = None, *, pressure_only: bool = False) -> CycleSet:
    """Assemble a :class:`CycleSet` from derived blocks (as yielded by the pipeline), with the
    recording's ``metadata`` and its ``engine`` (default: parsed from ``metadata``).

    ``pressure_only``: a recording without crank kinematics (an angle-domain import) gives its cycles
    with ``omega_rad_s`` and ``alpha_rad_s2`` NaN, for what needs only the pressure (`plot`'s pressure
    and p-V figures); without it such a recording is a :class:`NoKinematicsError`, as a model needs them."""
    kin: list[B.Kinematics] = []
    pressure: dict[int, B.CylinderPressure] = {}
    merged: dict[int, B.MergedPressure] = {}
    metric_rows: dict[int, dict[int, B.CycleMetrics]] = {}
    dropped: list[tuple[int, str]] = []
    for b in derived_blocks:
        if isinstance(b, B.Kinematics):
            kin.append(b)
        elif isinstance(b, B.CylinderPressure):
            pressure[b.cycle] = b
        elif isinstance(b, B.MergedPressure):
            merged[b.cycle] = b
        elif isinstance(b, B.CycleMetrics):
            metric_rows.setdefault(b.cycle, {})[b.cylinder] = b
    if not merged:
        raise NoCyclesError("no processed cycles (no /derived/merged messages); process the recording first "
                            "(`crankpress process`)")
    src = (metadata or {}).get("source")
    no_kinematics = not kin and isinstance(src, dict) and src.get("kind") == "angle_domain"
    if no_kinematics and not pressure_only:
        raise NoKinematicsError("an angle-domain recording (pressure exported per crank angle) has no crank "
                                "kinematics (crank speed and acceleration, what a model reconstructs pressure "
                                "from); its per-cycle figures are in /derived/cycles (crankpress process); "
                                "use a recording of the crank's encoder or tooth wheel, processed")
    first = next(iter(merged.values()))
    step, n = first.step_deg, first.pressure_bar.shape[0]
    n_cyl = next(iter(pressure.values())).pressure_bar.shape[1] if pressure else 0
    cylinders = _indicated((metadata or {}).get("provenance", {}).get("indicated_cylinders"), metric_rows, n_cyl)
    column = {c: i for i, c in enumerate(cylinders)}
    fine_step, take = step, slice(0, None, 1)
    if kin:
        kin_step = max(float(b.step_deg) for b in kin)
        if kin_step > step * (1.0 + 1e-9):  # a tooth wheel's kinematics on its pitch: a sample every kin_step
            take = pitch_samples(kin, step, n, first.theta0_deg)
            step, n = kin_step, len(range(n)[take])
        lo, w, a = kinematics_on_grid(kin, step)
        size = w.shape[0]
    rows = []
    for k in sorted(merged):
        m = merged[k]
        theta0 = m.theta0_deg + fine_step * take.start
        g0 = int(round(theta0 / step))
        if no_kinematics:  # pressure_only: the pressure's cycles, speed and acceleration not known
            wk = ak = np.full(n, np.nan)
        elif not kin or g0 - lo < 0 or g0 - lo + n > size:
            dropped.append((k, "kinematics do not cover the cycle"))
            continue
        else:
            wk, ak = w[g0 - lo:g0 - lo + n], a[g0 - lo:g0 - lo + n]
        if not no_kinematics and (np.isnan(wk).any() or np.isnan(ak).any()):
            dropped.append((k, "kinematics missing in the cycle (excluded revolution)"))
            continue
        if k not in pressure:
            dropped.append((k, "no cylinder pressures"))
            continue
        clipped = sorted(c for c, mb in metric_rows.get(k, {}).items() if mb.flags & B.CycleFlag.SATURATED)
        if clipped:  # a clipped trace is not the pressure: neither a target to train on nor a truth to score
            dropped.append((k, f"cylinder {clipped[0]} clipped at the ADC rail or a flat top (SATURATED)"))
            continue
        rows.append((k, theta0 + step * np.arange(n), wk, ak, m.pressure_bar[take], pressure[k].pressure_bar[take],
                     m.time_s))
    metrics = {f: np.full((len(rows), n_cyl), np.nan) for f in METRIC_FIELDS}
    for i, (k, *_rest) in enumerate(rows):
        for c, mb in metric_rows.get(k, {}).items():
            for f in METRIC_FIELDS:
                metrics[f][i, column[c]] = getattr(mb, f)
    if not rows:
        k, why = dropped[0]
        raise NoCyclesError(f"no complete cycles: {len(dropped)} of {len(merged)} dropped, e.g. cycle {k}: {why}; "
                            "only complete cycles are trained on, predicted and scored (`crankpress info` shows "
                            "what the processing flagged)")
    return CycleSet(
        cycles=np.array([r[0] for r in rows], dtype=np.int64),
        theta_deg=np.stack([r[1] for r in rows]),
        omega_rad_s=np.stack([r[2] for r in rows]),
        alpha_rad_s2=np.stack([r[3] for r in rows]),
        merged_bar=np.stack([r[4] for r in rows]),
        pressure_bar=np.stack([r[5] for r in rows]),
        metrics=metrics,
        dropped=tuple(dropped),
        metadata=dict(metadata or {}),
        time_s=np.array([r[6] for r in rows]),
        cylinders=cylinders,
        engine=engine,  # type: ignore[arg-type]  # None: __post_init__ parses it from the metadata
    )


def kinematics_on_grid(kin: list[B.Kinematics], step_deg: float) -> tuple[int, np.ndarray, np.ndarray]:
    """The kinematics blocks ``kin`` (at least one) in one pair of arrays indexed by convention-frame grid
    index of step ``step_deg``: ``(lo, omega_rad_s, alpha_rad_s2)``, sample ``i`` at grid index ``lo + i``
    (angle ``(lo + i) * step_deg``), NaN where no block has a sample."""
    idx = np.concatenate([np.round(((b.first_index + np.arange(len(b))) * b.step_deg + b.frame_offset_deg)
                                   / step_deg).astype(np.int64) for b in kin])
    lo = int(idx.min())
    size = int(idx.max()) - lo + 1
    w = np.full(size, np.nan)
    a = np.full(size, np.nan)
    w[idx - lo] = np.concatenate([b.omega_rad_s for b in kin])
    a[idx - lo] = np.concatenate([b.alpha_rad_s2 for b in kin])
    return lo, w, a


def pitch_note(cs: CycleSet) -> str | None:
    """A sentence when ``cs``'s cycles are on a coarser grid than the recording's processed pressure
    (a tooth wheel's pitch, :func:`pitch_samples`), else None."""
    prov = cs.metadata.get("provenance") if isinstance(cs.metadata, dict) else None
    processed = prov.get("step_deg") if isinstance(prov, dict) else None
    if not isinstance(processed, (int, float)) or not cs.step_deg > float(processed) * (1.0 + 1e-9):
        return None
    return (f"its crank kinematics are on the tooth wheel's {cs.step_deg:g} deg pitch: the model works on that "
            f"grid, with the pressure taken every {cs.step_deg / float(processed):g}th sample of the processed "
            f"{float(processed):g} deg grid")


def pitch_samples(kin: list[B.Kinematics], step_deg: float, n: int, theta0_deg: float) -> slice:
    """Where kinematics on a coarser grid (a tooth wheel's: a sample per tooth pitch) have their samples
    among the ``n`` samples of a cycle on the pressure's grid of step ``step_deg`` that starts at
    ``theta0_deg`` (deg): a slice ``i0::f``, ``f`` pressure steps to a pitch. A cycle of a
    :class:`CycleSet` is on one grid, so the pressure is taken there (what ``process --step PITCH``
    would resample it on).

    Raises
    ------
    NoKinematicsError
        The pitch is not a whole number of pressure steps that divides the cycle, or the kinematics'
        samples lie between the pressure's (the message says which ``--step`` to process with).
    """
    pitch = max(float(b.step_deg) for b in kin)
    f = int(round(pitch / step_deg))
    first = [((b.first_index * b.step_deg + b.frame_offset_deg) / step_deg) for b in kin]
    aligned = (abs(pitch / step_deg - f) <= 1e-9 * f and n % f == 0
               and all(abs(float(b.step_deg) - pitch) <= 1e-9 * pitch for b in kin)
               and all(abs(g - round(g)) <= 1e-6 for g in first)
               and len({int(round(g)) % f for g in first}) == 1)
    if not aligned:
        raise NoKinematicsError(
            f"its crank speed and acceleration are on a {pitch:g} deg grid (a tooth wheel's pitch), its pressure "
            f"on {step_deg:g} deg, and the one is not every n-th sample of the other: its cycles (what train, "
            f"predict, evaluate and plot read) need both on one grid; process the recording again with "
            f"`crankpress process --step {pitch:g}`")
    return slice((int(round(first[0])) - int(round(theta0_deg / step_deg))) % f, None, f)


def _indicated(recorded: Iterable[int] | None, metric_rows: dict, n_cyl: int) -> tuple:
    """Engine cylinders of the pressure columns: the provenance's ``indicated_cylinders``,
    else the cylinders of the metrics when they are as many as the columns, else 1..n."""
    if recorded:
        cyl = tuple(int(c) for c in recorded)
        if len(cyl) != n_cyl:
            raise ValueError(f"provenance.indicated_cylinders {list(cyl)} does not match the {n_cyl} pressure "
                             f"columns of /derived/pressure")
        return cyl
    seen = sorted({c for row in metric_rows.values() for c in row})
    return tuple(seen) if len(seen) == n_cyl else tuple(range(1, n_cyl + 1))


#: The provenance keys of a processed recording's crank calibration (written by process/derived.py).
CALIBRATION_KEYS = ("encoder_calibration", "tooth_calibration")


def crank_calibrated(metadata: dict) -> bool | None:
    """Whether a processed recording's crank kinematics were calibrated (``process --encoder`` or
    ``--tooth-calibration``), from its provenance (:data:`CALIBRATION_KEYS`); None when it says neither
    (an angle-domain export, a file of another tool)."""
    prov = metadata.get("provenance") if isinstance(metadata, dict) else None
    for key in CALIBRATION_KEYS:
        v = prov.get(key) if isinstance(prov, dict) else None
        if isinstance(v, str):
            return not v.startswith(UNCALIBRATED_PREFIX)
    return None


class NoKinematicsError(ValueError):
    """The processed recording has pressure but no crank kinematics (an angle-domain export)."""


class NoCyclesError(ValueError):
    """A processed recording (or a raw one) holds no cycle a model can read; the message says why."""


def load_cycles(path: str | Path, *, pressure_only: bool = False) -> CycleSet:
    """:class:`CycleSet` of a processed recording (written by ``crankpress process``); ``pressure_only``:
    an angle-domain import's cycles too, their speed and acceleration NaN (:func:`cycle_set`)."""
    from ..recording.reader import open_recording

    rec = open_recording(path)
    made = rec.metadata.get("prediction") if isinstance(rec.metadata, dict) else None
    if isinstance(made, dict):  # predict's output: the reconstruction beside the measured merged trace only
        source = made.get("recording")
        raise NoCyclesError(f"{path}: a predicted recording (written by `crankpress predict` with the model "
                            f"{made.get('model', '?')}), not a processed one; give the processed recording it was "
                            f"predicted from{f' ({source})' if isinstance(source, str) else ''}")
    topics = ["/derived/kinematics", "/derived/pressure", "/derived/merged", "/derived/cycles"]
    try:
        return cycle_set((b for _, _, b in rec.iter_messages(topics)), rec.metadata, pressure_only=pressure_only)
    except (NoKinematicsError, NoCyclesError) as exc:  # they say what the recording is and what to do
        raise type(exc)(f"{path}: {exc}") from None
    except ValueError as exc:
        raise ValueError(f"{path}: {exc} (expected a processed recording, from `crankpress process`)") from None


@dataclass(frozen=True)
class MisfireTable:
    """The misfire checks of a processed recording (``/derived/misfire``), one row per firing in
    recording order: numpy arrays of :class:`~crankpress.recording.blocks.MisfireCheck`'s fields."""

    cycle: np.ndarray
    cylinder: np.ndarray
    firing_tdc_deg: np.ndarray
    roughness: np.ndarray
    threshold: np.ndarray
    misfire: np.ndarray  # MisfireClass values
    time_s: np.ndarray

    def __len__(self) -> int:
        return int(self.cycle.shape[0])

    def misfires(self) -> list[tuple[int, int]]:
        """(cycle, cylinder) of every firing rated a misfire."""
        sel = self.misfire == int(B.MisfireClass.MISFIRE)
        return [(int(k), int(c)) for k, c in zip(self.cycle[sel], self.cylinder[sel])]


def load_misfires(path: str | Path) -> MisfireTable:
    """:class:`MisfireTable` of a processed recording (``crankpress process`` writes it).

    Raises
    ------
    ValueError
        The file has no ``/derived/misfire`` messages (not processed, or processed without kinematics).
    """
    from ..recording.reader import open_recording

    rows = [b for _, _, b in open_recording(path).iter_messages(["/derived/misfire"])
            if isinstance(b, B.MisfireCheck)]
    if not rows:
        raise ValueError(f"{path}: no misfire checks (no /derived/misfire messages); process a recording with "
                         "crank kinematics first (`crankpress process`)")
    cols = {f: np.array([getattr(r, f) for r in rows]) for f in
            ("cycle", "cylinder", "firing_tdc_deg", "roughness", "threshold", "misfire", "time_s")}
    return MisfireTable(**cols)
