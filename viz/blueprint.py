"""The default Rerun layout and the look of every series: pure functions, nothing logged here.

:func:`build_blueprint` returns the layout; :func:`series_style` says how the series at
an entity path is drawn (name, colour, lines or points); :func:`playback_lead_deg` how far
the trace panels reach ahead of the time cursor when a recording is played back. They
depend only on their arguments, so they are tested without a viewer.
"""

from __future__ import annotations

import re

import rerun as rr
import rerun.blueprint as rrb

from ..conventions import CYCLE_DEG
from . import paths as P

#: Crank angle the trace panels (speed, acceleration, pressures, encoder) show, deg: two engine cycles.
WINDOW_DEG = int(2 * CYCLE_DEG)

#: Cylinder colours (RGB), cylinder k uses ``CYLINDER_COLORS[(k - 1) % 6]``.
CYLINDER_COLORS = ((228, 26, 28), (77, 175, 74), (55, 126, 184), (152, 78, 163), (255, 127, 0), (166, 86, 40))
MERGED_COLOR = (240, 240, 240)
TARGET_COLOR = (200, 200, 200)
PREDICTED_COLOR = (255, 150, 30)
TRAIN_COLOR = (55, 126, 184)
VAL_COLOR = (255, 127, 0)
BEST_COLOR = (255, 255, 0)

#: Engine cycles the p-V view shows: the current one and those before it.
PV_CYCLES = 4

_CYL = re.compile(r"cyl(\d+)")


def _cylinder_color(path: str) -> tuple[int, int, int] | None:
    m = _CYL.search(path)
    return CYLINDER_COLORS[(int(m.group(1)) - 1) % len(CYLINDER_COLORS)] if m else None


def series_style(path: str) -> rr.SeriesLines | rr.SeriesPoints | None:
    """How the scalar series at ``path`` is drawn, or ``None`` for Rerun's default.

    Per-cycle values (``/cycles/...``, ``/model/error/...``, the best epoch) are points;
    traces are lines. Returns a ``rr.SeriesLines`` or ``rr.SeriesPoints`` archetype.
    """
    leaf = path.rsplit("/", 1)[-1]
    if path == P.TRAINING_BEST:
        return rr.SeriesPoints(names="best epoch", colors=BEST_COLOR, markers="diamond", marker_sizes=6.0)
    if path.startswith(P.TRAINING + "/"):
        color: tuple[int, int, int] | None = TRAIN_COLOR if leaf.startswith("train") else VAL_COLOR
        return rr.SeriesLines(names=leaf.replace("_", " "), colors=color, widths=1.5)
    if path.startswith((P.CYCLES + "/", P.MODEL_CYCLES + "/", P.TRUTH_CYCLES + "/")):
        m = _CYL.search(path)
        name = f"cyl {m.group(1)}" if m else leaf
        return rr.SeriesPoints(names=name, colors=_cylinder_color(path), markers="circle", marker_sizes=2.0)
    if path.startswith(P.MODEL_BAND + "/"):
        m = _CYL.search(path)
        cyl = f"cyl {m.group(1)}" if m else ""
        if leaf == P.BAND_LEAVES[0]:
            return rr.SeriesPoints(names=cyl, colors=_cylinder_color(path), markers="circle", marker_sizes=2.0)
        return rr.SeriesLines(names=f"{cyl} {'+' if leaf == P.BAND_LEAVES[1] else '-'}2σ", colors=_cylinder_color(path),
                              widths=0.7)
    if path.startswith(P.MODEL_ERROR + "/"):
        return rr.SeriesPoints(names=leaf.replace("_", " "), colors=PREDICTED_COLOR, markers="circle",
                               marker_sizes=2.0)
    if path == P.MODEL_TARGET:
        return rr.SeriesLines(names="target", colors=TARGET_COLOR, widths=1.5)
    if path == P.MODEL_PREDICTED:
        return rr.SeriesLines(names="reconstructed", colors=PREDICTED_COLOR, widths=1.5)
    if path.startswith(P.COMBUSTION + "/"):
        m = _CYL.search(leaf)
        return rr.SeriesLines(names=f"cyl {m.group(1)}" if m else leaf, colors=_cylinder_color(leaf), widths=1.0)
    if path == P.PRESSURE_MERGED:
        return rr.SeriesLines(names="merged", colors=MERGED_COLOR, widths=1.0)
    color = _cylinder_color(leaf)
    if color is not None:
        return rr.SeriesLines(names=leaf.replace("_", " "), colors=color, widths=1.0)
    if leaf.endswith("_raw_rad_s") or leaf.endswith("_raw_rad_s2"):
        return rr.SeriesLines(names=leaf.replace("_", " "), colors=(120, 120, 120), widths=1.0)
    return None


def playback_lead_deg(start_deg: float, first_cycle_deg: float | None, *, window_deg: int = WINDOW_DEG) -> int:
    """How far the trace panels reach ahead of the time cursor in playback, deg.

    A viewer opens a recording with its time cursor at the start of the timeline
    (``start_deg``: the first crank angle logged); the window ``[cursor - (window_deg - lead),
    cursor + lead]`` then holds the first complete cycle ``[first_cycle_deg, first_cycle_deg +
    720)``, and it still does with the cursor on that cycle's start. The lead is at least one
    cycle and at most ``window_deg``; ``first_cycle_deg`` None (no pressure logged): ``window_deg``.

    Examples
    --------
    >>> playback_lead_deg(362, 600)  # the window at the opening cursor: [362 - 482, 362 + 958]
    958
    >>> playback_lead_deg(600, 600)
    720
    """
    if not CYCLE_DEG <= window_deg:
        raise ValueError(f"window_deg must be at least one engine cycle ({CYCLE_DEG:g} deg), got {window_deg}")
    if first_cycle_deg is None:
        return int(window_deg)
    need = int(round(first_cycle_deg + CYCLE_DEG - start_deg))
    return int(min(max(need, CYCLE_DEG), window_deg))


def _window(timeline: str, deg: int, lead_deg: int = 0) -> rrb.VisibleTimeRange:
    """Show ``deg`` of ``timeline``, from ``deg - lead_deg`` before the cursor to ``lead_deg`` after it."""
    return rrb.VisibleTimeRange(timeline, start=rrb.TimeRangeBoundary.cursor_relative(seq=lead_deg - deg),
                                end=rrb.TimeRangeBoundary.cursor_relative(seq=lead_deg))


def _everything(*timelines: str) -> list:
    """Show the whole of each timeline (per-cycle figures: every cycle at once)."""
    return [rrb.VisibleTimeRange(t, start=rrb.TimeRangeBoundary.infinite(), end=rrb.TimeRangeBoundary.infinite())
            for t in timelines]


def _whole_axis():
    """An x axis of its own showing every cycle (not linked to the crank-angle window views)."""
    import rerun.blueprint.archetypes as rba
    import rerun.blueprint.components as rbc
    from rerun.encodings import TimeRange

    return rba.TimeAxis(link=rbc.LinkAxis.Independent,
                        view_range=TimeRange(start=rrb.TimeRangeBoundary.infinite(),
                                             end=rrb.TimeRangeBoundary.infinite()))


def _engine_tab(angle: rrb.VisibleTimeRange, model: bool, provenance: rrb.View, n_cylinders: int,
                band: bool = False) -> rrb.Container:
    whole = _everything(P.CRANK_ANGLE, P.CYCLE, P.TIME)
    kin = rrb.Vertical(
        rrb.TimeSeriesView(name="Crank speed, rad/s", origin=P.KINEMATICS,
                           contents=P.KIN_OMEGA, time_ranges=angle),
        rrb.TimeSeriesView(name="Crank acceleration, rad/s²", origin=P.KINEMATICS,
                           contents=P.KIN_ALPHA, time_ranges=angle),
    )
    pressure = [rrb.TimeSeriesView(name="Cylinder pressures, bar", origin=P.PRESSURE, time_ranges=angle)]
    per_cycle = [rrb.TimeSeriesView(name="Pmax per cycle, bar", origin=P.CYCLES, time_ranges=whole,
                                    axis_x=_whole_axis(),
                                    contents=[P.cycle_metric(k, "pmax_bar") for k in range(1, n_cylinders + 1)])]
    if band:
        per_cycle.append(rrb.TimeSeriesView(name="Reconstructed Pmax ± 2σ per cycle, bar", origin=P.MODEL_BAND,
                                            time_ranges=whole, axis_x=_whole_axis()))
    if model:
        pressure.append(rrb.TimeSeriesView(name="Target vs reconstructed, bar", origin=P.MODEL,
                                           contents=[P.MODEL_TARGET, P.MODEL_PREDICTED], time_ranges=angle))
        per_cycle += [
            rrb.TimeSeriesView(name="Pmax error per cycle, %", origin=P.MODEL_ERROR,
                               contents=P.MODEL_ERROR_PMAX, time_ranges=whole, axis_x=_whole_axis()),
            rrb.TimeSeriesView(name="Angle-of-Pmax error per cycle, deg", origin=P.MODEL_ERROR,
                               contents=P.MODEL_ERROR_ANGLE, time_ranges=whole, axis_x=_whole_axis()),
        ]
    return rrb.Horizontal(
        kin,
        rrb.Vertical(*pressure),
        rrb.Vertical(*per_cycle, provenance, row_shares=[2] * len(per_cycle) + [1]),
        column_shares=[1, 1.2, 1], name="Engine",
    )


def _combustion_tab(angle: rrb.VisibleTimeRange, lead_deg: int) -> rrb.Container:
    """p-V log-log of the last :data:`PV_CYCLES` cycles, heat release and dp/dtheta over the
    crank-angle window, and the per-cycle scatters (every cycle)."""
    import rerun.blueprint.archetypes as rba

    recent = _window(P.CRANK_ANGLE, int(PV_CYCLES * CYCLE_DEG), lead_deg)
    whole = _everything(P.CRANK_ANGLE, P.CYCLE, P.TIME)
    off = rba.Rulers(False)  # the views are flipped (y up) below their origin: a ruler would show -y
    return rrb.Horizontal(
        rrb.Spatial2DView(name=f"p-V log-log, last {PV_CYCLES} cycles (log10 V cm³ →, log10 p bar ↑)",
                          origin=P.COMBUSTION, contents=f"{P.COMBUSTION_PV}/**", time_ranges=recent, rulers=off),
        rrb.Vertical(
            rrb.TimeSeriesView(name="Heat release (net, cumulative), J", origin=P.HEAT_RELEASE, time_ranges=angle),
            rrb.TimeSeriesView(name="Heat release rate dQ/dθ, J/deg", origin=P.HEAT_RATE, time_ranges=angle),
            rrb.TimeSeriesView(name="Pressure rise rate dp/dθ, bar/deg", origin=P.PRESSURE_RISE, time_ranges=angle),
        ),
        rrb.Vertical(
            rrb.Spatial2DView(name="Pmax ↑ against its angle →, per cycle", origin=P.COMBUSTION,
                              contents=f"{P.COMBUSTION_PMAX}/**",
                              time_ranges=whole, rulers=off),
            rrb.Spatial2DView(name="Net IMEP ↑ against MFB50 →, per cycle", origin=P.COMBUSTION,
                              contents=f"{P.COMBUSTION_IMEP}/**",
                              time_ranges=whole, rulers=off),
        ),
        column_shares=[1.2, 1.2, 1], name="Combustion",
    )


def build_blueprint(*, n_cylinders: int = 3, model: bool = True, training: bool = True, raw: bool = True,
                    window_deg: int = WINDOW_DEG, lead_deg: int = 0, timeline: str = P.CRANK_ANGLE,
                    band: bool = False, combustion: bool = True, open_tab: str = "Engine",
                    teeth: bool = False) -> rrb.Blueprint:
    """The default crankpress layout.

    Parameters
    ----------
    n_cylinders : int
        Cylinders shown in the per-cycle Pmax view.
    model : bool
        Show target against reconstructed pressure and the per-cycle model errors.
    training : bool
        Add a "Training" tab: per-epoch train and validation error, the chosen epoch
        marked (the ``epoch`` timeline).
    raw : bool
        Add a "Raw" tab: encoder periods (tooth periods with ``teeth``), ADC channels, set points and
        events.
    window_deg : int
        Crank angle the traces (speed, acceleration, pressures, encoder) show, deg (1440 = two
        engine cycles).
    lead_deg : int
        How much of that lies after the time cursor. 0 (live work: the cursor follows the newest
        data) shows the last two cycles, so the last complete one is in view while the next is
        still being processed; playback uses :func:`playback_lead_deg`, so that the first complete
        cycle is in view where the viewer opens the recording.
    timeline : str
        Timeline selected when the viewer opens (``crank_angle``, ``epoch`` for a training run).
    band : bool
        Add the reconstructed Pmax per cycle with its 2-sigma error bar (``/model/band``: a
        predicted recording).
    combustion : bool
        Add a "Combustion" tab: the p-V diagram (log-log) of the last :data:`PV_CYCLES` cycles,
        the heat release, its rate and dp/dtheta over the crank-angle window, and the per-cycle
        scatters Pmax against its angle and net IMEP against MFB50
        (:mod:`crankpress.viz.log_combustion`).
    open_tab : str
        The tab shown when the viewer opens ("Engine", "Combustion", ...).
    teeth : bool
        The crank is a tooth wheel: the "Raw" tab shows its tooth periods (``/raw/teeth``, time
        timeline) where an encoder's periods would be.

        The time cursor is not part of a blueprint in rerun-sdk 0.46: a live viewer follows the
        newest data (:func:`crankpress.viz.stream.open_viewer` asks it to), a recording opens at
        the start of the timeline.

    Returns
    -------
    rerun.blueprint.Blueprint
        Tabs "Engine" (kinematics, per-cylinder and merged pressure, model, per-cycle
        Pmax and errors, the provenance text), then "Combustion", "Training" and "Raw" if asked.

    Examples
    --------
    >>> bp = build_blueprint(training=False)
    """
    if not 0 <= lead_deg <= window_deg:
        raise ValueError(f"lead_deg must be 0..window_deg ({window_deg}), got {lead_deg}")
    angle = _window(P.CRANK_ANGLE, int(window_deg), int(lead_deg))
    provenance = rrb.TextDocumentView(name="Test point and provenance", origin=P.PROVENANCE)
    tabs = [_engine_tab(angle, model, provenance, int(n_cylinders), band)]
    if combustion:
        tabs.append(_combustion_tab(angle, int(lead_deg)))
    if training:
        tabs.append(rrb.Horizontal(
            rrb.TimeSeriesView(name="Training curves (epoch timeline)", origin=P.TRAINING),
            rrb.TextDocumentView(name="Test point and provenance", origin=P.PROVENANCE),
            column_shares=[3, 1], name="Training",
        ))
    if raw:
        tabs.append(rrb.Vertical(
            rrb.TimeSeriesView(name="Tooth periods, ticks (time timeline)", origin=P.RAW_TEETH) if teeth else
            rrb.TimeSeriesView(name="Encoder periods, ticks", origin=P.RAW_ENCODER, time_ranges=angle),
            rrb.TimeSeriesView(name="ADC channels (time timeline)", origin=P.RAW_ADC),
            rrb.Horizontal(
                rrb.TimeSeriesView(name="Set points", origin=P.SETPOINT),
                rrb.TextLogView(name="Events", origin=P.EVENTS),
            ),
            name="Raw",
        ))
    names = [str(t.name) for t in tabs]
    if open_tab not in names:
        raise ValueError(f"open_tab must be one of {', '.join(names)}, got {open_tab!r}")
    return rrb.Blueprint(
        rrb.Tabs(*tabs, active_tab=names.index(open_tab)),
        rrb.TimePanel(timeline=timeline),  # no play_state or cursor in rerun-sdk 0.46, see open_viewer
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        collapse_panels=False,
    )
