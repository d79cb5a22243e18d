"""The processing chain: raw blocks in, derived blocks out, live or offline.

Two configurations of one chain (:attr:`PipelineConfig.kind`, chosen from a recording's
topics by :func:`recording_kind`):

```
"encoder" (test-bed encoder + ADC):
CounterBlock ─► edges ─► revolutions ─┬─► kinematics ─────────────► Kinematics
AnalogBlock ──────────────────────────┴─► pressure ─► cycles ─┬──► CylinderPressure, MergedPressure
                                                              └──► CycleMetrics (+ Marker for skips)
"teeth" (production tooth wheel, e.g. an imported CAN log):
ToothBlock ─► teeth ─► kinematics ─► Kinematics (wheel frame, tooth resolution)
```

:func:`pipeline_step` is itself a pure ``(state, block) -> (state, outputs)`` stage made
of the stages above (:func:`pipeline_init` / :func:`pipeline_flush` start and end it).
There is one driver, :func:`run`, a generator over any iterable of blocks (a file being
read), and its push form :class:`LivePipeline`, a recorder listener beside a recording
being made; both yield the derived blocks as soon as they are complete. On the encoder
path kinematics is held back until the firing TDC is known, so that every derived block
is in the convention frame (0 deg = firing TDC of cylinder 1); a tooth wheel alone cannot
tell the firing TDC, so that path stays in the wheel frame (0 = the first tooth after the
gap of the first synchronised revolution).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field

from ..engine import EngineDescription, EngineGeometry, resolve_engine
from ..recording import blocks as B
from .calibration import EncoderCalibration
from .coalesce import AnalogRun
from .cycles import CyclesConfig, cycles_flush, cycles_init, cycles_step
from .edges import EdgeState, edges_step
from .kinematics import CrankGrid, KinematicsState, kinematics_flush, kinematics_init, kinematics_step
from .metrics import MetricsConfig, cycle_metrics_array
from .pressure import PressureConfig, pressure_init, pressure_step
from .revolutions import RevolutionState, revolutions_step
from .state import evolve
from .teeth import TeethState, teeth_init, teeth_step, tooth_kinematics_init
from .tooth_calibration import ToothCalibration

#: Values of :attr:`PipelineConfig.kind`.
KINDS = ("encoder", "teeth")


def recording_kind(topics) -> str:
    """Which configuration of the chain processes a recording with these topics.

    ``"encoder"`` when it has raw encoder topics (``/raw/encoder/...``), else ``"teeth"``
    when it has tooth topics (``/raw/teeth/...``).

    Raises
    ------
    ValueError
        Neither (not a raw recording).
    """
    topics = list(topics)
    if any(t.startswith("/raw/encoder/") for t in topics):
        return "encoder"
    if any(t.startswith("/raw/teeth/") for t in topics):
        return "teeth"
    raise ValueError("no raw encoder topics (/raw/encoder/...) nor tooth topics (/raw/teeth/...); "
                     "is it a raw recording?")


@dataclass(frozen=True)
class PipelineConfig:
    """What the chain needs to know besides the data.

    Parameters
    ----------
    kind : {"encoder", "teeth"}
        ``"encoder"``: counter + ADC blocks -> kinematics, pressure, cycles, metrics;
        ``"teeth"``: tooth blocks -> kinematics only, on the nominal tooth pitch grid
        (``step_deg``, ``pressure``, ``cycles``, ``metrics`` and ``with_pressure`` do not
        apply). Blocks of the other kind are ignored.
    calibration : EncoderCalibration or ToothCalibration, optional
        The mark (``"encoder"``) or tooth (``"teeth"``) angles; None = nominal spacing.
    step_deg : float
        Crank-angle grid step of the encoder path, deg.
    geometry : EngineGeometry
        The engine (volumes for IMEP, heat release; nominal firing TDCs).
    tdc_offset_deg : float or None
        The 1 ppr index edge (encoder path) or the reference tooth (wheel) lies this many
        crank deg after the firing TDC of cylinder 1
        (:data:`crankpress.conventions.TDC_OFFSET_CONVENTION`); the encoder path adds it to
        every mark angle, so that every derived angle is in the convention frame. None =
        not known (the encoder path takes 0).
    cylinder_tdc_offset_deg : tuple of float, optional
        Per-cylinder correction of the firing TDC: cylinder ``c`` fires at
        ``geometry.firing_tdc_deg[c] + cylinder_tdc_offset_deg[c]`` (None: no correction).
        The correction of cylinder 1 moves the frame itself (0 deg stays its firing TDC).
    """

    kind: str = "encoder"
    calibration: EncoderCalibration | ToothCalibration | None = None
    step_deg: float = 1.0
    geometry: EngineGeometry = field(default_factory=EngineGeometry)
    pressure: PressureConfig | None = None
    cycles: CyclesConfig | None = None
    metrics: MetricsConfig | None = None
    with_pressure: bool = True
    tdc_offset_deg: float | None = 0.0
    cylinder_tdc_offset_deg: tuple | None = None

    @classmethod
    def from_metadata(cls, metadata: dict, engine: EngineDescription | None = None, **kwargs) -> PipelineConfig:
        """Config with the engine of a recording: ``engine`` (e.g. an ``--engine`` file) if
        given, else the ``engine`` metadata section, else the built-in defaults
        (:func:`crankpress.engine.resolve_engine`): geometry and TDC offsets."""
        desc, _ = resolve_engine(metadata, engine)
        return cls.from_engine(desc, **kwargs)

    @classmethod
    def from_engine(cls, engine: EngineDescription, **kwargs) -> PipelineConfig:
        """Config with an engine description's geometry and TDC offsets."""
        return cls(geometry=engine.geometry, tdc_offset_deg=engine.tdc_offset_deg,
                   cylinder_tdc_offset_deg=engine.cylinder_tdc_offset_deg, **kwargs)

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ValueError(f"PipelineConfig.kind must be one of {KINDS}, got {self.kind!r}")
        corr = self.cylinder_tdc_offset_deg
        if corr is not None and len(corr) != self.geometry.n_cylinders:
            raise ValueError(f"cylinder_tdc_offset_deg has {len(corr)} entries, the engine has "
                             f"{self.geometry.n_cylinders} cylinders")

    @property
    def index_angle_deg(self) -> float:
        """Convention-frame angle of the index edge: ``tdc_offset_deg`` less the correction of
        cylinder 1, deg (what the encoder path adds to every mark angle)."""
        corr = self.cylinder_tdc_offset_deg
        return float((self.tdc_offset_deg or 0.0) - (corr[0] if corr is not None else 0.0))

    @property
    def firing_tdc_deg(self) -> tuple:
        """Corrected firing TDC of every cylinder in the convention frame, deg."""
        tdc = self.geometry.firing_tdc_deg
        corr = self.cylinder_tdc_offset_deg
        if corr is None:
            return tuple(float(t) for t in tdc)
        return tuple(float(t + c - corr[0]) for t, c in zip(tdc, corr))


@dataclass(frozen=True)
class PipelineState:
    config: PipelineConfig
    edges: EdgeState
    revs: RevolutionState
    kin: KinematicsState | None  # tooth path: None until the first ToothBlock tells the wheel
    pressure: object | None
    cycles: object | None
    held: tuple = ()  # CrankGrid pieces waiting for the firing TDC
    reported_excluded: int = 0
    teeth: TeethState | None = None


def pipeline_init(config: PipelineConfig | None = None, timebase_hz: float = 80e6) -> PipelineState:
    """Fresh state of the whole chain."""
    cfg = config or PipelineConfig()
    if cfg.kind == "teeth":  # the wheel (teeth, gap, timer) is known from the first ToothBlock
        return PipelineState(cfg, EdgeState(), RevolutionState(), None, None, None)
    ppr = cfg.calibration.ppr if cfg.calibration is not None else 360
    marks = _marks_in_frame(cfg.calibration, ppr, cfg.index_angle_deg)
    kin = kinematics_init(marks, ppr=ppr, step_deg=cfg.step_deg, timebase_hz=timebase_hz)
    pressure = cycles = None
    if cfg.with_pressure:
        pcfg = cfg.pressure or PressureConfig(grid_step_deg=cfg.step_deg, cylinder_channels=tuple(
            f"p_cyl{c + 1}" for c in range(cfg.geometry.n_cylinders)))
        cyc_cfg = cfg.cycles or CyclesConfig(firing_tdc_deg=cfg.firing_tdc_deg)
        pressure = pressure_init(marks, pcfg, timebase_hz)
        cycles = cycles_init(cyc_cfg, pcfg.fine_step_deg, pcfg.grid_step_deg)
    return PipelineState(cfg, EdgeState(), RevolutionState(ppr=ppr), kin, pressure, cycles)


def _marks_in_frame(calibration: EncoderCalibration | None, ppr: int, index_deg: float) -> EncoderCalibration:
    """The mark table with the index edge at ``index_deg`` (the one place the TDC offset enters
    the encoder path: every node ``360 r + mark_deg[k]`` then lies in the convention frame,
    up to the 0/360 deg firing-TDC decision)."""
    cal = calibration if calibration is not None else EncoderCalibration.nominal(ppr)
    if index_deg == 0.0:
        return cal
    return dataclasses.replace(cal, mark_deg=cal.mark_deg + index_deg)


def _phase(state: PipelineState) -> float | None:
    if state.cycles is None:
        return 0.0  # without pressure the trigger is taken as the firing TDC
    return state.cycles.phase_deg


def _kinematics_block(grid: CrankGrid, offset_deg: float) -> B.Kinematics:
    return B.Kinematics(grid.segment, grid.first_index, grid.step_deg, offset_deg, grid.t_s, grid.omega_rad_s,
                        grid.alpha_rad_s2, grid.omega_raw_rad_s, grid.alpha_raw_rad_s2, float(grid.t_s[0]))


def _release_kinematics(state: PipelineState, new: list, out: list) -> PipelineState:
    held = state.held + tuple(new)
    phase = _phase(state)
    if phase is None:
        return evolve(state, held=held)
    out.extend(_kinematics_block(g, phase) for g in held)
    return evolve(state, held=())


def _cycle_outputs(state: PipelineState, cyc_out, out: list) -> None:
    cfg = state.config
    for ec in cyc_out.engine_cycles:
        t0 = float(ec.t_s[0])
        out.append(B.CylinderPressure(ec.cycle, float(ec.theta_deg[0]), cfg.step_deg, ec.p_cyl_bar, t0))
        out.append(B.MergedPressure(ec.cycle, float(ec.theta_deg[0]), cfg.step_deg, ec.p_bar, t0))
    ccs = cyc_out.cylinder_cycles
    # columns: pmax, theta_pmax, imep net, imep gross, pmep, mfb10, mfb50, mfb90 (, heat)
    for cc, m in zip(ccs, cycle_metrics_array(ccs, cfg.geometry, cfg.metrics, cyc_out.fine_runs).tolist()):
        out.append(B.CycleMetrics(cc.cycle, cc.cylinder, cc.firing_tdc_deg, m[0], m[1], m[2], m[3], m[4],
                                  m[5], m[6], m[7], cc.t_firing_tdc_s))
    for sk in cyc_out.skipped:
        what = f"cycle {sk.cycle}" + (f" cylinder {sk.cylinder}" if sk.cylinder else "")
        out.append(B.Marker(0.0, "skipped_cycle", f"{what}: {sk.reason}", "/derived/cycles",
                            {"cycle": str(sk.cycle), "cylinder": str(sk.cylinder)}))


def pipeline_step(state: PipelineState, block) -> tuple[PipelineState, list]:
    """Feed one raw block; return the new state and the derived blocks now complete."""
    out: list = []
    changes = {}
    if state.config.kind == "teeth":
        return _tooth_step(state, block) if isinstance(block, B.ToothBlock) else (state, out)
    if isinstance(block, B.CounterBlock):
        edges_state, edges = edges_step(state.edges, block)
        revs_state, revs = revolutions_step(state.revs, edges)
        if not len(revs):
            return evolve(state, edges=edges_state, revs=revs_state), out
        changes.update(edges=edges_state, revs=revs_state)
        if revs.reasons:
            where = {int(r): i for i, r in enumerate(revs.index)}
            for r, reason in revs.reasons:
                out.append(B.Marker(float(revs.start_ticks[where[r]] / edges.timebase_hz),
                                    "excluded_revolution", f"revolution {r}: {reason}", "/raw/encoder/deg",
                                    {"revolution": str(r)}))
        kin_state, grids = kinematics_step(state.kin, revs)
        changes["kin"] = kin_state
        item = revs
    elif isinstance(block, (B.AnalogBlock, AnalogRun)):
        grids, item = [], block
    else:
        return state, out
    if state.pressure is not None:
        p_state, p_out = pressure_step(state.pressure, item)
        changes["pressure"] = p_state
        if p_out.fine:
            c_state, c_out = cycles_step(state.cycles, p_out)
            changes["cycles"] = c_state
            state = evolve(state, **changes)
            changes = {}
            _cycle_outputs(state, c_out, out)
    if changes:
        state = evolve(state, **changes)
    if grids or state.held:
        state = _release_kinematics(state, grids, out)
    return state, out


def _tooth_step(state: PipelineState, block: B.ToothBlock) -> tuple[PipelineState, list]:
    """:func:`pipeline_step` of the tooth path: teeth -> kinematics, in the wheel frame."""
    teeth_state, kin = state.teeth, state.kin
    if teeth_state is None:
        teeth_state = teeth_init(block.teeth, block.missing)
        kin = tooth_kinematics_init(state.config.calibration, teeth=block.teeth, missing=block.missing,
                                    timer_hz=block.timer_hz)
    teeth_state, revs = teeth_step(teeth_state, block)
    out = [B.Marker(block.time_s, "excluded_revolution", f"revolution {r}: {reason}",
                    f"/raw/teeth/{block.channel}", {"revolution": str(r)}) for r, reason in revs.reasons]
    kin, grids = kinematics_step(kin, revs)
    out.extend(_kinematics_block(g, 0.0) for g in grids)
    return evolve(state, teeth=teeth_state, kin=kin), out


def pipeline_flush(state: PipelineState) -> tuple[PipelineState, list]:
    """End of the record: finish every stage."""
    out: list = []
    if state.kin is None:  # tooth path without a single ToothBlock
        return state, out
    kin_state, grids = kinematics_flush(state.kin)
    state = evolve(state, kin=kin_state)
    if state.cycles is not None:
        c_state, c_out = cycles_flush(state.cycles)
        state = evolve(state, cycles=c_state)
        _cycle_outputs(state, c_out, out)
    if _phase(state) is None and (state.held or grids):
        out.append(B.Marker(0.0, "no_firing_tdc",
                            "the firing TDC was never decided; kinematics left in the trigger frame",
                            "/derived/kinematics"))
        state = evolve(state, cycles=evolve(state.cycles, phase_deg=0.0))
    state = _release_kinematics(state, grids, out)
    return state, out


def run(blocks: Iterable, config: PipelineConfig | None = None, listeners=()) -> Iterator:
    """Run the chain over raw blocks, yielding the derived blocks as they complete.

    The one driver of the chain (offline; :class:`LivePipeline` is its push form).

    Parameters
    ----------
    blocks : iterable
        Raw blocks in recording order (other types than the chain's are ignored), e.g.
        those of a file, coalesced (:func:`~crankpress.process.coalesce.coalesce`).
    config : PipelineConfig, optional
    listeners : sequence of callables
        Each gets every derived block too, before it is yielded (e.g. a viewer).

    Yields
    ------
    Derived blocks (Kinematics, CylinderPressure, MergedPressure, CycleMetrics, Marker).
    """
    state = pipeline_init(config)
    for block in blocks:
        state, out = pipeline_step(state, block)
        yield from _emit(out, listeners)
    state, out = pipeline_flush(state)
    yield from _emit(out, listeners)


def _emit(out: list, listeners) -> list:
    for d in out:
        for listener in listeners:
            listener(d)
    return out


class LivePipeline:
    """The chain as a recorder listener, pushed one raw block at a time (``record --process``).

    The same :func:`pipeline_step` / :func:`pipeline_flush` as :func:`run`, so the derived
    blocks equal those of processing the finished file.

    Parameters
    ----------
    config : PipelineConfig
    sinks : sequence of callables
        Each gets every derived block as soon as it is complete (a derived-file
        recorder's ``write``, a viewer listener, ...).

    Attributes
    ----------
    counts : dict
        Derived blocks handed on so far, by type name.
    """

    def __init__(self, config: PipelineConfig, sinks=()):
        self.state = pipeline_init(config)
        self.sinks = list(sinks)
        self.counts: dict[str, int] = {}

    def _hand_on(self, out: list) -> None:
        for d in _emit(out, self.sinks):
            name = type(d).__name__
            self.counts[name] = self.counts.get(name, 0) + 1

    def __call__(self, block) -> None:
        """Feed one raw block (the recorder calls this for every block it writes)."""
        self.state, out = pipeline_step(self.state, block)
        self._hand_on(out)

    def finish(self) -> None:
        """End of the recording: flush every stage."""
        self.state, out = pipeline_flush(self.state)
        self._hand_on(out)
