"""The processing chain: raw blocks in, derived blocks out, live or offline.

```
CounterBlock ─► edges ─► revolutions ─┬─► kinematics ─────────────► Kinematics
AnalogBlock ──────────────────────────┴─► pressure ─► cycles ─┬──► CylinderPressure, MergedPressure
                                                              └──► CycleMetrics (+ Marker for skips)
```

:func:`pipeline_step` is itself a pure ``(state, block) -> (state, outputs)`` stage made
of the stages above; :func:`process_blocks_live` runs it over any iterable of blocks (a
file being read, or a source being recorded) and yields the derived blocks as soon as
they are complete. Kinematics is held back until the firing TDC is known, so that every
derived block is in the convention frame (0 deg = firing TDC of cylinder 1).
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field

from ..engine import EngineGeometry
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


@dataclass(frozen=True)
class PipelineConfig:
    """What the chain needs to know besides the data."""

    calibration: EncoderCalibration | None = None
    step_deg: float = 1.0
    geometry: EngineGeometry = field(default_factory=EngineGeometry)
    pressure: PressureConfig | None = None
    cycles: CyclesConfig | None = None
    metrics: MetricsConfig | None = None
    with_pressure: bool = True

    @classmethod
    def from_metadata(cls, metadata: dict, **kwargs) -> PipelineConfig:
        """Config with the engine geometry of a recording's ``engine`` metadata section."""
        eng = metadata.get("engine", {})
        names = ("bore_m", "stroke_m", "conrod_m", "compression_ratio", "n_cylinders")
        geo = EngineGeometry(**{k: eng[k] for k in names if k in eng},
                             **({"firing_tdc_deg": tuple(eng["firing_tdc_deg"])} if "firing_tdc_deg" in eng else {}))
        return cls(geometry=geo, **kwargs)


@dataclass(frozen=True)
class PipelineState:
    config: PipelineConfig
    edges: EdgeState
    revs: RevolutionState
    kin: KinematicsState
    pressure: object | None
    cycles: object | None
    held: tuple = ()  # CrankGrid pieces waiting for the firing TDC
    reported_excluded: int = 0


def pipeline_init(config: PipelineConfig | None = None, timebase_hz: float = 80e6) -> PipelineState:
    """Fresh state of the whole chain."""
    cfg = config or PipelineConfig()
    ppr = cfg.calibration.ppr if cfg.calibration is not None else 360
    kin = kinematics_init(cfg.calibration, ppr=ppr, step_deg=cfg.step_deg, timebase_hz=timebase_hz)
    pressure = cycles = None
    if cfg.with_pressure:
        pcfg = cfg.pressure or PressureConfig(grid_step_deg=cfg.step_deg)
        cyc_cfg = cfg.cycles or CyclesConfig(firing_tdc_deg=tuple(cfg.geometry.firing_tdc_deg))
        pressure = pressure_init(cfg.calibration, pcfg, timebase_hz)
        cycles = cycles_init(cyc_cfg, pcfg.fine_step_deg, pcfg.grid_step_deg)
    return PipelineState(cfg, EdgeState(), RevolutionState(ppr=ppr), kin, pressure, cycles)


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


def pipeline_flush(state: PipelineState) -> tuple[PipelineState, list]:
    """End of the record: finish every stage."""
    out: list = []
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


def process_blocks_live(blocks: Iterable, config: PipelineConfig | None = None) -> Iterator:
    """Run the chain over raw blocks, yielding derived blocks as they complete."""
    state = pipeline_init(config)
    for block in blocks:
        state, out = pipeline_step(state, block)
        yield from out
    state, out = pipeline_flush(state)
    yield from out
