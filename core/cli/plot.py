"""``crankpress plot``: a figure of a recording or a calibration table as a PNG or SVG file.

The file is read here through the project's readers (:func:`~crankpress.recording.reader.open_recording`,
:class:`~crankpress.recording.info.RecordingInfo`, :func:`~crankpress.process.dataset.load_cycles`,
the calibration tables' ``load``) and its arrays are handed to :mod:`crankpress.viz.plot`, the only
module that imports matplotlib. What a file can give depends on its kind (:data:`WHATS`): a raw
recording its speed from the encoder edges, a processed one its pressures, speed, p-V diagram and
per-cycle figures (an angle-domain import all but the speed; one processed without cylinder pressure
its speed only), a predicted one (``crankpress predict``) its reconstruction, a calibration table
its mark errors.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from .options import (
    NON_NEGATIVE_INT,
    POSITIVE_INT,
    add_command,
    add_input,
    add_output,
    add_overwrite,
    beside_input,
    output_or_default,
)

if TYPE_CHECKING:
    import numpy as np
    from matplotlib.figure import Figure

    from ..model.evaluate import CycleErrors
    from ..process.dataset import CycleSet
    from ..recording.reader import Recording
    from ..viz.combustion import CylinderTraces

#: What each kind of file can be plotted as; the first is the default.
WHATS = {
    "raw": ("speed",),
    "processed": ("pressure", "speed", "pv", "cycles", "heat-release", "dp-dtheta", "scatter"),
    "kinematics": ("speed",),  # processed without cylinder pressure: its crank speed only
    "predicted": ("reconstruction", "pressure", "cycles"),
    "calibration": ("calibration",),
}
#: Every --what, with what it shows (the --help).
WHAT_HELP = {
    "calibration": "mark (or tooth) errors, true angle minus nominal, against the mark index (calibration table)",
    "speed": "crank speed (rpm): against time from the encoder edges (raw) or against crank angle over the "
             "shown cycles (processed)",
    "pressure": "cylinder pressures (bar) against crank angle over the shown cycles (processed; predicted: "
                "the measured and reconstructed merged trace)",
    "pv": "p-V diagram (log-log) of one cylinder over the shown cycle, volumes from the recording's engine "
          "(processed)",
    "cycles": "Pmax, its angle and net IMEP per cylinder against the cycle number (processed; predicted: "
              "the reconstruction's)",
    "reconstruction": "reconstructed against measured merged pressure over the shown cycle, and the Pmax "
                      "error of every cycle (predicted)",
    "heat-release": "net apparent heat release (J) and its rate (J/deg) against the cylinder's crank angle over "
                    "the heat-release window, per cylinder over the shown cycles (processed)",
    "dp-dtheta": "pressure rise rate dp/dθ (bar/deg) against the cylinder's crank angle, per cylinder over the "
                 "shown cycles, the largest rise marked (processed)",
    "scatter": "per-cycle scatters: Pmax against its angle, net IMEP against MFB50, per cylinder (processed)",
}
#: Revolutions of a raw recording whose speed is shown mark by mark (a firing pulse is a few tens of marks).
RAW_DETAIL_REVOLUTIONS = 4


def add_plot(sub: argparse._SubParsersAction) -> None:
    defaults = "; ".join(f"{kind}: {whats[0]}" for kind, whats in WHATS.items())
    p = add_command(
        sub, "plot", run_plot,
        help="draw a recording or a calibration table as a PNG or SVG picture (no viewer, no display)",
        description="\n".join([
            *_wrapped("Draw one figure of a recording (raw, processed or predicted) or of a calibration table "
                      "(.json from `crankpress calibrate`) into a PNG or SVG file, with matplotlib (the plot "
                      "extra: pip install 'crankpress[plot]'). No display is needed."),
            "", "--what:",
            *(line for w, h in WHAT_HELP.items() for line in _wrapped(f"{w:<15} {h}", "  ", " " * 18)),
            "", *_wrapped(f"default --what by kind of file: {defaults}. A --what the file cannot give is "
                          "refused, naming those it can."),
        ]),
        epilog=(
            "examples:\n"
            "  crankpress plot recordings/encoder.json -o docs/img/calibration.png\n"
            "  crankpress plot recordings/nominal.mcap -o speed.png\n"
            "  crankpress plot recordings/nominal_processed.mcap --what pv --cylinder 2 -o pv.svg\n"
            "  crankpress plot recordings/nominal_pred.mcap --what reconstruction --cycle 20 -o rec.png"
        ),
    )
    add_input(p, "file", expects="a .mcap recording or a calibration .json",
              help="recording (.mcap: raw, processed or predicted) or calibration table (.json)")
    from ..recording.output import OutputKind

    add_output(p, f"picture to write: .png or .svg ({beside_input(OutputKind.IMAGE, '_<what>')}, e.g. x_speed.png)")
    add_overwrite(p)
    p.add_argument("--what", choices=tuple(WHAT_HELP), help="the figure (default: by kind of file, see above)")
    p.add_argument("--cycle", type=NON_NEGATIVE_INT, metavar="N",
                   help="engine cycle to show (pressure, speed, pv, reconstruction; default: the first complete one)")
    p.add_argument("--count", type=POSITIVE_INT, default=1, metavar="N",
                   help="consecutive cycles to show from --cycle (pressure, speed of a processed file; default 1)")
    p.add_argument("--cylinder", type=POSITIVE_INT, metavar="K",
                   help="only cylinder K (pressure, cycles, reconstruction; pv: default the first indicated one)")


def _wrapped(text: str, first: str = "", rest: str = "") -> list[str]:
    import textwrap

    from ..wording import MAX_LINE_CHARS

    return textwrap.wrap(text, MAX_LINE_CHARS - 2, initial_indent=first, subsequent_indent=rest)


def file_kind(path: Path) -> tuple[str, Recording | None]:
    """``("calibration", None)`` for a .json file, else the recording opened and its kind:
    ``predicted`` (it has ``/model/merged``), ``processed`` (``/derived/merged``), ``kinematics``
    (processed without cylinder pressure: ``/derived/kinematics`` only) or ``raw``."""
    if path.suffix.lower() == ".json":
        return "calibration", None
    from ..recording.info import PREDICTED_MERGED_TOPIC
    from ..recording.reader import open_recording

    rec = open_recording(path)
    topics = {t.topic for t in rec.topics()}
    if PREDICTED_MERGED_TOPIC in topics:
        return "predicted", rec
    if "/derived/merged" in topics:
        return "processed", rec
    if "/derived/kinematics" in topics:
        return "kinematics", rec
    return "raw", rec


def choose_what(kind: str, what: str | None, path: Path, raw_kind: str | None = None) -> str:
    """The figure to draw: ``what``, or the kind's default; ValueError naming those the file can give."""
    whats = WHATS[kind] if raw_kind in (None, "encoder") else ()
    if not whats:
        raise ValueError(f"{path}: a raw {raw_kind} recording gives no figure before processing; process it "
                         "(crankpress process) and plot the processed file")
    if what is None:
        return whats[0]
    if what not in whats:
        can = ", ".join(f"--what {w}" for w in whats)
        raise ValueError(f"--what {what}: {path} is a {kind} {_noun(kind)}, which gives {can}; use one of them")
    return what


def _noun(kind: str) -> str:
    return "table" if kind == "calibration" else "recording"


def operating_point(metadata: dict, measured_rpm: float | None = None) -> str:
    """``1000 rpm, 10 Nm`` from the recording's test point (``coast-down`` for one); the
    measured speed when the test point does not say it; "" when nothing is known."""
    tp = metadata.get("test_point") or {}
    if not isinstance(tp, dict):
        tp = {}
    if tp.get("mode") == "coast_down":
        return "coast-down"
    parts = []
    speed = tp.get("speed_rpm")
    if isinstance(speed, (int, float)):
        parts.append(f"{speed:g} rpm")
    elif measured_rpm is not None:
        parts.append(f"{measured_rpm:.0f} rpm measured")
    load = tp.get("load_nm")
    if isinstance(load, (int, float)):  # four digits: a motored run's brake torque is stored to six (-5.91803)
        parts.append(f"{load:.4g} Nm")
    if tp.get("mode") == "motored":
        parts.append("motored")
    return ", ".join(parts)


def _title(path: Path, point: str, detail: str = "") -> str:
    return ": ".join(s for s in (path.name, ", ".join(t for t in (point, detail) if t)) if s)


@dataclass(frozen=True)
class Shown:
    """The cycles a figure shows: row indices into the file's cycles and their numbers."""

    rows: np.ndarray
    cycles: np.ndarray

    @property
    def detail(self) -> str:
        k = [int(c) for c in self.cycles]
        return f"cycle {k[0]}" if len(k) == 1 else f"cycles {k[0]}-{k[-1]}"


def shown_cycles(cycles: np.ndarray, first: int | None, count: int, path: Path) -> Shown:
    """The rows of ``count`` consecutive cycles from engine cycle ``first`` (None: the first);
    ValueError naming --cycle and the cycles the file holds."""
    import numpy as np

    cycles = np.asarray(cycles, dtype=np.int64)
    if first is None:
        start = 0
    else:
        found = np.flatnonzero(cycles == first)
        if not found.size:
            raise ValueError(f"--cycle {first}: {path} holds complete cycles {_ranges(cycles)}; choose one of them")
        start = int(found[0])
    rows = np.arange(start, min(start + count, len(cycles)))
    return Shown(rows, cycles[rows])


def _ranges(cycles: np.ndarray) -> str:
    """``2-40, 42-57`` of sorted cycle numbers."""
    out, k = [], [int(c) for c in cycles]
    i = 0
    while i < len(k):
        j = i
        while j + 1 < len(k) and k[j + 1] == k[j] + 1:
            j += 1
        out.append(str(k[i]) if i == j else f"{k[i]}-{k[j]}")
        i = j + 1
    return ", ".join(out)


def cylinder_columns(cylinders: tuple, wanted: int | None, path: Path) -> list[int]:
    """Columns of the cylinders to show: all, or that of ``--cylinder`` (ValueError when not indicated)."""
    if wanted is None:
        return list(range(len(cylinders)))
    if wanted not in cylinders:
        raise ValueError(f"--cylinder {wanted}: {path} has the pressure of cylinder"
                         f"{'s' if len(cylinders) != 1 else ''} {', '.join(map(str, cylinders))}; choose one of them")
    return [list(cylinders).index(wanted)]


def _joined(cs: CycleSet, shown: Shown, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Crank angle (relative to the first shown cycle's TDC frame) and ``values`` of the shown
    cycles end to end."""
    theta = cs.theta_deg[shown.rows] - 720.0 * float(shown.cycles[0])
    return theta.reshape(-1), values[shown.rows].reshape(-1, *values.shape[2:])


# ---------------------------------------------------------------- the figures of each kind

def calibration_plot(path: Path) -> Figure:
    """The mark errors of an encoder calibration table (tooth errors of a tooth-wheel one)."""
    import numpy as np

    from ..documents import loads_json
    from ..process.calibration import CALIBRATION_KIND, CalibrationError, EncoderCalibration, read_text
    from ..process.tooth_calibration import TOOTH_CALIBRATION_KIND, ToothCalibration
    from ..viz.plot import calibration_figure

    text = read_text(path)
    try:
        kind = loads_json(text).get("kind")
    except (ValueError, AttributeError):
        kind = None
    if kind == TOOTH_CALIBRATION_KIND:
        tooth = ToothCalibration.load(path)
        return calibration_figure(tooth.error_deg, what="tooth",
                                  title=_title(path, f"{tooth.wheel.name} wheel", _used(tooth.revolutions_used)))
    if kind != CALIBRATION_KIND:
        raise CalibrationError(f"{path}: not a calibration table (its kind is not {CALIBRATION_KIND} or "
                               f"{TOOTH_CALIBRATION_KIND}); give the .json of `crankpress calibrate`, or a recording "
                               "(.mcap)")
    enc = EncoderCalibration.load(path)
    error = enc.mark_deg - np.arange(enc.ppr) * (360.0 / enc.ppr)
    return calibration_figure(error, title=_title(path, f"{enc.ppr} ppr encoder", _used(enc.revolutions_used)))


def _used(revolutions: int) -> str:
    from ..wording import plural

    return f"from {plural(revolutions, 'revolution')}" if revolutions else ""


def interval_rpm(angle_deg: float, times_s: np.ndarray) -> np.ndarray:
    """Revolutions per time (:func:`~crankpress.conventions.revolutions_per_time_rpm`) over each
    interval of ``angle_deg`` between consecutive edge times, rpm."""
    import numpy as np

    from ..conventions import revolutions_per_time_rpm

    return np.asarray(revolutions_per_time_rpm(angle_deg, np.diff(times_s)))  # type: ignore[arg-type]  # elementwise


def raw_speed_plot(rec: Recording, path: Path) -> Figure:
    """Crank speed against time from a raw recording's encoder edges: per revolution over the
    whole file (1 ppr edges), and mark by mark over its first :data:`RAW_DETAIL_REVOLUTIONS`."""
    import numpy as np

    from ..conventions import ENCODER_PPR, revolutions_per_time_rpm
    from ..process.calibration import encoder_ppr
    from ..process.edges import counter_origin_from_metadata, edges_init, edges_step
    from ..recording import blocks as B
    from ..recording.info import ENCODER_TOPICS
    from ..viz.plot import speed_figure
    from ..wording import plural

    ppr = encoder_ppr(rec.metadata) or ENCODER_PPR
    state = edges_init(counter_origin_from_metadata(rec.metadata))
    times: dict[str, list[np.ndarray]] = {}
    for topic, _, block in rec.iter_messages(ENCODER_TOPICS):  # not process.offline: its import takes seconds
        if not isinstance(block, B.CounterBlock):
            raise ValueError(f"{path}: topic {topic}: {type(block).__name__}, expected counter blocks")
        state, edges = edges_step(state, block)
        times.setdefault(edges.channel, []).append(edges.seconds())
    fine = np.concatenate(times.get("deg", [np.zeros(0)]))
    rev = np.concatenate(times.get("rev", [np.zeros(0)]))
    panels: list[tuple[list[tuple[str, np.ndarray, np.ndarray]], str]] = []
    if rev.size >= 2:
        panels.append(([("per revolution (1 ppr edges)", 0.5 * (rev[1:] + rev[:-1]),
                         interval_rpm(360.0, rev))], "time (s since the start trigger)"))
    if fine.size >= 3:
        t = fine[:RAW_DETAIL_REVOLUTIONS * ppr + 1]
        panels.append(([(f"every mark ({ppr} ppr track, not calibrated), the first "
                         f"{plural(RAW_DETAIL_REVOLUTIONS, 'revolution')}", 0.5 * (t[1:] + t[:-1]),
                         interval_rpm(360.0 / ppr, t))], "time (s since the start trigger)"))
    if not panels:
        raise ValueError(f"{path}: no encoder edges to measure the speed from (topics {', '.join(ENCODER_TOPICS)})")
    # revolutions per time over the 1 ppr edges, as process.offline.measured_speed_rpm measures it
    measured = revolutions_per_time_rpm(360.0 * (rev.size - 1), float(rev[-1] - rev[0])) if rev.size >= 2 else None
    point = operating_point(rec.metadata, measured)
    return speed_figure(panels, title=_title(path, point, "raw encoder"))


def processed_plot(what: str, path: Path, rec: Recording, args: argparse.Namespace) -> Figure:
    """A figure of a processed recording: the per-cycle figures (``cycles``, ``scatter``) of every
    cycle of ``/derived/cycles`` (:func:`read_cycle_figures`), the traces of the complete cycles
    (:func:`~crankpress.process.dataset.load_cycles`)."""
    import numpy as np

    from ..conventions import rad_s_to_rpm, speed_over_angle_rpm, wrap_local_deg
    from ..process.dataset import load_cycles
    from ..viz import plot as V

    if what in ("cycles", "scatter"):  # every cycle of /derived/cycles, flagged ones marked (not only load_cycles')
        pc = read_cycle_figures(rec, path)
        cols = cylinder_columns(pc.cylinders, args.cylinder, path)
        keys = V.CYCLE_FIGURES if what == "cycles" else ("pmax_bar", "theta_pmax_deg", "imep_net_bar", "mfb50_deg")
        figures = {k: pc.figures[k][:, cols] for k in keys}
        flagged = pc.flags[:, cols] != 0
        n_flagged = int(flagged.sum())
        detail = f"{len(pc.cycles)} cycles" + (f", {n_flagged} cylinder-cycles flagged (x)" if n_flagged else "")
        title = _title(path, operating_point(rec.metadata, pc.measured_rpm), detail)
        if what == "cycles":
            return V.cycles_figure(pc.cycles, figures, [pc.cylinders[c] for c in cols], title=title, source="measured",
                                   flagged=flagged)
        return V.scatter_figure(figures, [pc.cylinders[c] for c in cols], title=title, flagged=flagged)
    src = rec.metadata.get("source") if isinstance(rec.metadata, dict) else None
    if what == "speed" and isinstance(src, dict) and src.get("kind") == "angle_domain" \
            and "/derived/kinematics" not in {t.topic for t in rec.topics()}:
        can = ", ".join(f"--what {w}" for w in WHATS["processed"] if w != "speed")
        raise ValueError(f"--what speed: {path} is an angle-domain import (pressure per crank angle), which has no "
                         f"crank speed; use {can}")
    cs = load_cycles(path, pressure_only=True)  # an angle-domain import's pressure too (its speed NaN)
    measured = float(speed_over_angle_rpm(cs.omega_rad_s.ravel()))
    point = operating_point(cs.metadata, measured if np.isfinite(measured) else None)
    count = 1 if what == "pv" else args.count
    shown = shown_cycles(cs.cycles, args.cycle, count, path)
    if what in ("heat-release", "dp-dtheta"):
        return combustion_plot(what, cs, shown, path, args, _title(path, point, shown.detail))
    if what == "speed":
        lines = [(f"cycle {int(cs.cycles[r])}", cs.theta_deg[r] - 720.0 * float(cs.cycles[r]),
                  np.asarray(rad_s_to_rpm(cs.omega_rad_s[r]))) for r in shown.rows]
        return V.speed_figure([(lines, "crank angle (deg, 0 = firing TDC of cylinder 1)")],
                              title=_title(path, point, shown.detail))
    if what == "pressure":
        cols = cylinder_columns(cs.cylinders, args.cylinder, path)
        theta, p = _joined(cs, shown, cs.pressure_bar)
        traces = {f"cylinder {cs.cylinders[c]}": p[:, c] for c in cols}
        tdc = [t + 720.0 * k for k in range(len(shown.rows)) for t in (cs.firing_tdc_deg[c] for c in cols)]
        return V.pressure_figure(theta, traces, title=_title(path, point, shown.detail), firing_tdc_deg=tdc)
    # pv: one cylinder, one cycle
    cylinder = args.cylinder if args.cylinder is not None else cs.cylinders[0]
    (col,) = cylinder_columns(cs.cylinders, cylinder, path)
    geo = cs.engine.corrected_geometry()
    row = int(shown.rows[0])
    local = wrap_local_deg(cs.theta_deg[row] - cs.firing_tdc_deg[col])
    volume_cm3 = geo.cylinder_volume_m3(local) * 1e6
    return V.pv_figure(volume_cm3, cs.pressure_bar[row, :, col], label=f"cylinder {cylinder}",
                       title=_title(path, point, f"{shown.detail}, cylinder {cylinder}"))


def kinematics_speed_plot(rec: Recording, path: Path, args: argparse.Namespace) -> Figure:
    """The crank speed of a recording processed without cylinder pressure (an encoder, tooth wheel or CAN
    tooth log: ``/derived/kinematics`` only) against the crank angle of each shown engine cycle: cycle ``k``
    is ``720 k`` to ``720 k + 720`` deg of the file's frame, the cycles its kinematics cover whole."""
    import numpy as np

    from ..conventions import CYCLE_DEG, rad_s_to_rpm, speed_over_angle_rpm
    from ..process.dataset import kinematics_on_grid
    from ..recording import blocks as B
    from ..viz import plot as V

    kin = [b for b in rec.blocks("/derived/kinematics") if isinstance(b, B.Kinematics) and len(b)]
    if not kin:
        raise ValueError(f"{path}: its /derived/kinematics holds no sample; process its raw recording again "
                         "(`crankpress process`)")
    step = max(float(b.step_deg) for b in kin)
    lo, w, _ = kinematics_on_grid(kin, step)
    per_cycle = int(round(CYCLE_DEG / step))
    first, last = -(-lo // per_cycle), (lo + len(w)) // per_cycle - 1
    complete = [k for k in range(first, last + 1)
                if np.isfinite(w[k * per_cycle - lo:(k + 1) * per_cycle - lo]).all()]
    if not complete:
        raise ValueError(f"{path}: its crank kinematics cover no whole engine cycle (720 deg without an excluded "
                         "revolution); `crankpress info` shows what the processing excluded")
    shown = shown_cycles(np.array(complete), args.cycle, args.count, path)
    segs = [w[int(k) * per_cycle - lo:(int(k) + 1) * per_cycle - lo] for k in shown.cycles]
    lines = [(f"cycle {int(k)}", step * np.arange(per_cycle), np.asarray(rad_s_to_rpm(seg)))
             for k, seg in zip(shown.cycles, segs, strict=True)]
    frame = (rec.metadata.get("provenance") or {}).get("frame") if isinstance(rec.metadata, dict) else None
    xlabel = f"crank angle (deg, {frame})" if isinstance(frame, str) else "crank angle (deg)"
    measured = float(speed_over_angle_rpm(np.concatenate(segs)))
    detail = f"{shown.detail}, no cylinder pressure"
    return V.speed_figure([(lines, xlabel)], title=_title(path, operating_point(rec.metadata, measured), detail))


@dataclass(frozen=True)
class CycleFigures:
    """The per-cycle figures of a processed recording (``/derived/cycles``), every cycle that has
    any: arrays (cycles, cylinders), NaN (flags 0) where a cylinder has no row in a cycle."""

    cycles: np.ndarray
    cylinders: tuple
    figures: dict  # CycleMetrics field -> (n, n_cyl) float
    flags: np.ndarray  # (n, n_cyl) the CycleFlag bits
    measured_rpm: float | None  # from the firing times of consecutive cycles (None: no two consecutive)


def read_cycle_figures(rec: Recording, path: Path) -> CycleFigures:
    """:class:`CycleFigures` of every ``/derived/cycles`` row of ``rec`` (flagged ones too: the
    figures mark them, where :func:`~crankpress.process.dataset.load_cycles` leaves their cycles out)."""
    import numpy as np

    from ..process.dataset import METRIC_FIELDS
    from ..recording.blocks import CycleMetrics

    rows = [b for _, _, b in rec.iter_messages(["/derived/cycles"]) if isinstance(b, CycleMetrics)]
    if not rows:
        raise ValueError(f"{path}: no per-cycle figures (no /derived/cycles messages)")
    cycles = np.array(sorted({b.cycle for b in rows}), dtype=np.int64)
    cylinders = tuple(sorted({b.cylinder for b in rows}))
    row, col = {k: i for i, k in enumerate(cycles.tolist())}, {c: j for j, c in enumerate(cylinders)}
    figures = {f: np.full((len(cycles), len(cylinders)), np.nan) for f in METRIC_FIELDS}
    flags = np.zeros((len(cycles), len(cylinders)), dtype=np.int64)
    time_s = np.full(flags.shape, np.nan)
    for b in rows:
        i, j = row[b.cycle], col[b.cylinder]
        flags[i, j], time_s[i, j] = b.flags, b.time_s
        for f in METRIC_FIELDS:
            figures[f][i, j] = getattr(b, f)
    period = (np.diff(time_s, axis=0) / np.diff(cycles)[:, None])[np.diff(cycles) == 1]  # s per engine cycle
    period = period[np.isfinite(period) & (period > 0)]
    return CycleFigures(cycles, cylinders, figures, flags, 120.0 / float(np.median(period)) if period.size else None)


def combustion_traces(cs: CycleSet, rows: Sequence[int], cylinders: Sequence[int]) -> list[CylinderTraces]:
    """The combustion traces (:func:`crankpress.viz.combustion.cylinder_traces`, by the chain's rules:
    :func:`crankpress.cli.viewer.combustion_rules`) of ``cylinders`` in the cycles at ``rows`` of a
    :class:`~crankpress.process.dataset.CycleSet`: each over -360 .. 360 deg around the cylinder's
    firing TDC, from the rows of the cycle before, itself and the one after (a cylinder cycle left
    out where they are not all there)."""
    import numpy as np

    from ..viz.combustion import cylinder_traces
    from .viewer import combustion_rules

    rules = combustion_rules(cs.engine.corrected_geometry())
    step = float(cs.theta_deg[0, 1] - cs.theta_deg[0, 0])
    out = []
    for r in rows:
        k = int(cs.cycles[r])
        run = ([r - 1] if r >= 1 and int(cs.cycles[r - 1]) == k - 1 else []) + [r] \
            + ([r + 1] if r + 1 < len(cs) and int(cs.cycles[r + 1]) == k + 1 else [])
        for cyl in cylinders:
            c = cs.cylinders.index(cyl)
            p = np.concatenate([cs.pressure_bar[q, :, c] for q in run])
            tdc = 720.0 * float(cs.cycles[r]) + float(cs.firing_tdc_deg[c])
            t = cylinder_traces(rules, int(cs.cycles[r]), cyl, tdc, float(cs.theta_deg[run[0], 0]), step, p)
            if t is not None:
                out.append(t)
    return out


def no_window_message(cs: CycleSet, shown: Shown, path: Path) -> str:
    """Why no cylinder cycle of the shown cycles has its -360 .. 360 deg: the neighbouring cycles that
    are not complete cycles (with the reason :func:`~crankpress.process.dataset.load_cycles` left them
    out), and the cycles whose neighbours both are (or that none has)."""
    kept = {int(k) for k in cs.cycles}
    why = dict(cs.dropped)
    out = sorted({int(k) + d for k in shown.cycles for d in (-1, 1)} - kept)
    lacks = "; ".join(f"cycle {k}: {why.get(k, 'not in the file')}" for k in out)
    inner = [k for k in sorted(kept) if k - 1 in kept and k + 1 in kept]
    advice = (f"choose a --cycle whose neighbours are complete too: {_ranges(np.asarray(inner))}" if inner else
              f"no cycle of the file has both neighbours complete (complete cycles: {_ranges(cs.cycles)})")
    return (f"{path}: {shown.detail} has no cylinder cycle whose -360 .. 360 deg are all in complete cycles"
            + (f" (left out: {lacks})" if lacks else "") + f"; {advice}")


def combustion_plot(what: str, cs: CycleSet, shown: Shown, path: Path, args: argparse.Namespace,
                    title: str) -> Figure:
    """The heat-release or dp/dtheta figure of the shown cycles (``--cylinder``: one cylinder)."""
    from ..process.metrics import MetricsConfig
    from ..viz import plot as V

    cols = cylinder_columns(cs.cylinders, args.cylinder, path)
    traces = combustion_traces(cs, [int(r) for r in shown.rows], [cs.cylinders[c] for c in cols])
    if not traces:
        raise ValueError(no_window_message(cs, shown, path))
    cfg = MetricsConfig()
    local = [(f"cylinder {t.cylinder}, cycle {t.cycle}", t.local_deg) for t in traces]
    if what == "heat-release":
        return V.heat_release_figure([(label, x, t.q_cum_j, t.dq_j_deg) for (label, x), t in zip(local, traces)],
                                     title=title, window_deg=tuple(cfg.hr_window_deg))
    return V.pressure_rise_figure([(label, x, t.dp_bar_deg) for (label, x), t in zip(local, traces)], title=title,
                                  window_deg=tuple(cfg.pmax_search_deg))


@dataclass(frozen=True)
class Predicted:
    """The arrays of a predicted recording: measured and reconstructed merged traces per
    cycle, the reconstruction's per-cycle figures, its engine and indicated cylinders."""

    cycles: np.ndarray
    theta0_deg: np.ndarray  # (n,) absolute angle of each cycle's first sample
    step_deg: float
    measured_bar: np.ndarray  # (n, N)
    reconstructed_bar: np.ndarray  # (n, N)
    figures: dict  # key of CYCLE_FIGURES -> (n, n_cyl)
    bands: dict  # key of CYCLE_FIGURES -> 2-sigma half widths (n, n_cyl), NaN without (model.uncertainty)
    flags: np.ndarray  # (n, n_cyl) the reconstruction's CycleFlag bits (its input's, MISFIRE, ...; 0 without a row)
    cylinders: tuple
    firing_tdc_deg: tuple  # of each indicated cylinder
    window_deg: float
    model: str
    metadata: dict


def _band_of_figure() -> dict[str, str]:
    from ..model.uncertainty import BAND_FIELDS

    return {"pmax_bar": BAND_FIELDS["pmax_pct"], "theta_pmax_deg": BAND_FIELDS["theta_deg"],
            "imep_net_bar": BAND_FIELDS["imep_pct"]}


def band_label(metadata: dict) -> str:
    """The legend entry of a predicted recording's error bar: its half width and where it comes
    from (the ``prediction.band`` metadata of ``crankpress predict``); "" without one."""
    band = (metadata.get("prediction") or {}).get("band")
    if not isinstance(band, dict) or band.get("source") in (None, "none"):
        return ""
    from ..wording import plural

    term = " + map term" if band.get("map_term") else ""
    n = band.get("cycles")
    source = plural(n, "validation cycle") if isinstance(n, int) and band.get("source") == "validation cycles" \
        else f"{n} {band.get('source')}"
    return f"±{band.get('sigmas', 2):g}σ error bar ({source}{term})"


def read_predicted(rec: Recording, path: Path) -> Predicted:
    """The :class:`Predicted` arrays of ``rec`` (a ``crankpress predict`` output)."""
    import numpy as np

    from ..conventions import owner_window_deg
    from ..recording import blocks as B
    from ..recording.info import PREDICTED_CYCLES_TOPIC, PREDICTED_MERGED_TOPIC, RecordingInfo
    from ..viz.plot import CYCLE_FIGURES

    band_of_figure = _band_of_figure()
    info = RecordingInfo.from_recording(rec)
    pred: dict[int, B.MergedPressure] = {}
    meas: dict[int, B.MergedPressure] = {}
    rows: dict[tuple[int, int], B.CycleMetrics] = {}
    model = ""
    for topic, _, block in rec.iter_messages([PREDICTED_MERGED_TOPIC, "/derived/merged", PREDICTED_CYCLES_TOPIC]):
        if isinstance(block, B.MergedPressure):
            (pred if topic == PREDICTED_MERGED_TOPIC else meas)[block.cycle] = block
        elif isinstance(block, B.CycleMetrics):
            rows[(block.cycle, block.cylinder)] = block
            model = model or block.source
    cycles = np.array(sorted(set(pred) & set(meas)), dtype=np.int64)
    if not cycles.size:
        raise ValueError(f"{path}: no cycle with both /model/merged and /derived/merged; expected the output of "
                         "`crankpress predict`")
    indicated = info.provenance.get("indicated_cylinders") or sorted({c for _, c in rows})
    cylinders = tuple(int(c) for c in indicated) or (1,)
    tdc_all = info.engine.corrected_geometry().firing_tdc_deg
    figures = {k: np.array([[getattr(rows[(int(k_), c)], k) if (int(k_), c) in rows else np.nan
                             for c in cylinders] for k_ in cycles]) for k in CYCLE_FIGURES}
    bands = {k: np.array([[getattr(rows[(int(k_), c)], f) if (int(k_), c) in rows else np.nan
                           for c in cylinders] for k_ in cycles]) for k, f in band_of_figure.items()}
    flags = np.array([[rows[(int(k_), c)].flags if (int(k_), c) in rows else 0 for c in cylinders] for k_ in cycles],
                     dtype=np.int64).reshape(len(cycles), len(cylinders))
    return Predicted(cycles, np.array([pred[int(k)].theta0_deg for k in cycles]), pred[int(cycles[0])].step_deg,
                     np.stack([meas[int(k)].pressure_bar for k in cycles]),
                     np.stack([pred[int(k)].pressure_bar for k in cycles]), figures, bands, flags, cylinders,
                     tuple(float(tdc_all[c - 1]) for c in cylinders), owner_window_deg(tdc_all), model or "model",
                     info.metadata)


def pmax_errors(pr: Predicted) -> CycleErrors:
    """Pmax and its angle, measured and reconstructed, per cycle and indicated cylinder, by the
    rule of ``crankpress evaluate`` (:func:`crankpress.model.evaluate.cycle_errors`; a cycle
    written as NaN is scored as zeros)."""
    import numpy as np

    from ..model.evaluate import cycle_errors

    theta0 = float(pr.theta0_deg[0]) - 720.0 * float(pr.cycles[0])
    return cycle_errors(np.nan_to_num(pr.reconstructed_bar), pr.measured_bar, theta0_deg=theta0,
                        step_deg=pr.step_deg, firing_tdc_deg=pr.firing_tdc_deg, window_deg=pr.window_deg)


def outside_note(metadata: dict[str, Any], n_cycles: int) -> str:
    """``39/39 cycles outside the model's range`` from a predicted recording's ``prediction``
    metadata (``outside_validity_cycles``, counted by predict); empty when none is."""
    k = (metadata.get("prediction") or {}).get("outside_validity_cycles")
    if not isinstance(k, int) or isinstance(k, bool) or k <= 0:
        return ""
    return f"{k}/{n_cycles} cycles outside the model's range"


def predicted_plot(what: str, path: Path, rec: Recording, args: argparse.Namespace) -> Figure:
    """A figure of a predicted recording (``crankpress predict``); its title says how many cycles
    predict flagged outside the model's validity range (:func:`outside_note`). The per-cycle figures
    draw the cylinder cycles whose reconstruction carries a CycleFlag (a misfire the crank kinematics
    found, a flag of the measured cycle) as crosses, and the title counts them."""
    import numpy as np

    from ..viz import plot as V

    pr = read_predicted(rec, path)
    point = ", ".join(t for t in (operating_point(pr.metadata), outside_note(pr.metadata, len(pr.cycles))) if t)
    if what == "cycles":
        cols = cylinder_columns(pr.cylinders, args.cylinder, path)
        flagged = pr.flags[:, cols] != 0
        n_flagged = int(flagged.sum())
        detail = f"{len(pr.cycles)} cycles" + (f", {n_flagged} cylinder-cycles flagged (x)" if n_flagged else "")
        return V.cycles_figure(pr.cycles, {k: v[:, cols] for k, v in pr.figures.items()},
                               [pr.cylinders[c] for c in cols], title=_title(path, point, detail),
                               source=f"reconstructed, {pr.model}", bands={k: v[:, cols] for k, v in pr.bands.items()},
                               band_label=band_label(pr.metadata), flagged=flagged)
    shown = shown_cycles(pr.cycles, args.cycle, 1 if what == "reconstruction" else args.count, path)
    n = pr.measured_bar.shape[1]
    theta = (pr.theta0_deg[shown.rows, None] - 720.0 * float(shown.cycles[0])
             + pr.step_deg * np.arange(n)).reshape(-1)
    measured = pr.measured_bar[shown.rows].reshape(-1)
    reconstructed = pr.reconstructed_bar[shown.rows].reshape(-1)
    if what == "pressure":
        return V.pressure_figure(theta, {"merged, measured": measured, f"merged, reconstructed ({pr.model})":
                                         reconstructed}, title=_title(path, point, shown.detail))
    cols = cylinder_columns(pr.cylinders, args.cylinder, path)
    err = pmax_errors(pr).pmax_err_pct
    err = np.where(np.isfinite(pr.reconstructed_bar).all(axis=1)[:, None], err, np.nan)  # implausible: NaN
    return V.reconstruction_figure(theta, measured, reconstructed, cycles=pr.cycles, pmax_err_pct=err[:, cols],
                                   cylinders=[pr.cylinders[c] for c in cols], shown_cycle=int(shown.cycles[0]),
                                   model=pr.model, title=_title(path, point, shown.detail))


def plot_figure(path: Path, args: argparse.Namespace,
                announce: Callable[[str], object] | None = None) -> tuple[str, Figure]:
    """The --what chosen for ``path`` and its figure; ``announce(what)`` is called once the
    figure is chosen, before the data are read."""
    kind, rec = file_kind(path)
    raw_kind = None
    if kind == "raw" and rec is not None:
        from ..recording.info import RecordingInfo

        info = RecordingInfo.from_recording(rec)
        raw_kind = info.kind.value if info.kind is not None else "unknown"
    what = choose_what(kind, args.what, path, raw_kind)
    if announce is not None:
        announce(what)
    if kind == "calibration":
        return what, calibration_plot(path)
    assert rec is not None
    if kind == "raw":
        return what, raw_speed_plot(rec, path)
    if kind == "processed":
        return what, processed_plot(what, path, rec, args)
    if kind == "kinematics":
        return what, kinematics_speed_plot(rec, path, args)
    return what, predicted_plot(what, path, rec, args)


def run_plot(args: argparse.Namespace) -> int:
    from ..recording.output import AtomicOutput, OutputKind
    from ..viz.plot import FORMATS

    def format_of(output: Path) -> str:
        fmt = FORMATS.get(output.suffix.lower())
        if fmt is None:
            raise ValueError(f"-o {output}: name a .png or .svg file (the suffix gives the format)")
        return fmt

    if args.output is not None:
        format_of(args.output)
    opened: list[AtomicOutput] = []
    from ..viz.plot import save_figure

    def announce(what: str) -> None:  # the figure is chosen: its default name is known (x.mcap -> x_speed.png)
        output_or_default(args, args.file, OutputKind.IMAGE, f"_{what}")
        opened.append(AtomicOutput(args.output, inputs=(args.file,), overwrite=args.overwrite, what=OutputKind.IMAGE))
        print(f"{args.file}: drawing the {what} figure", flush=True)

    what, fig = plot_figure(args.file, args, announce)
    out, fmt = opened[0], format_of(args.output)
    tmp = out.begin()
    try:
        save_figure(fig, tmp, fmt)
    except BaseException:
        out.abort()
        raise
    out.commit()
    print(f"wrote {args.output}: the {what} figure ({fmt.upper()}, {args.output.stat().st_size / 1024:.0f} kB)")
    return 0


COMMANDS = (add_plot,)
