"""The processing chain: raw blocks in, derived blocks out, live or offline.

Two configurations of one chain (:attr:`PipelineConfig.kind`, from the recording's declared
kind, :attr:`crankpress.recording.info.RecordingKind.chain`); :meth:`PipelineConfig.for_recording`
is the one constructor of the chain's settings for a recording:

```
"encoder" (test-bed encoder + ADC):
CounterBlock ─► edges ─► revolutions ─┬─► kinematics ─┬───────────► Kinematics
                                      │                └─► misfire ─► MisfireCheck
AnalogBlock ──────────────────────────┴─► pressure ─► cycles ─┬──► CylinderPressure, MergedPressure
                                                              └──► CycleMetrics (+ Marker for skips)
"teeth" (production tooth wheel: an imported pickup signal, a CAN log):
ToothBlock ─► teeth ─► tooth map ─────┬─► kinematics ─────────────► Kinematics (tooth resolution)
AnalogBlock ──────────────────────────┴─► pressure ─► cycles ─┬──► CylinderPressure, MergedPressure
                                                              └──► CycleMetrics (+ Marker for skips)
"angle" (an angle-domain export: pressure on a crank-angle axis, no crank signal):
AnalogBlock ─► (nodes from the declared axis, :mod:`.angle_domain`) ─► pressure ─► cycles ─► (as above)
```

On the tooth path the teeth are the nodes of the crank angle <-> time map (one per
present tooth, none in the gap; :mod:`.tooth_map` puts them at their angle from the
firing TDC, ``PipelineConfig.tdc_offset_deg``, and on the ADC's time base), and the
stages after it are the encoder path's.

:func:`pipeline_step` is itself a pure ``(state, block) -> (state, outputs)`` stage made
of the stages above (:func:`pipeline_init` / :func:`pipeline_flush` start and end it).
There is one driver, :func:`run`, a generator over any iterable of blocks (a file being
read), and its push form :class:`LivePipeline`, a recorder listener beside a recording
being made; both yield the derived blocks as soon as they are complete. With pressure,
kinematics is held back until the firing TDC is known, so that every derived block is in
the convention frame (0 deg = firing TDC of cylinder 1). A tooth wheel alone cannot tell
the firing TDC: without pressure (or without ``tdc_offset_deg``) the tooth path's angles
count from a TDC of cylinder 1 (or from the reference tooth, the *wheel frame*: 0 = the
first tooth after the gap of the first synchronised revolution), and the derived
recording's provenance says which (:func:`~crankpress.process.derived.frame_of`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from ..engine import EngineGeometry
from ..engine_description import PEGGING_METHODS, EngineDescription, corrected_firing_tdc_deg, index_angle_deg
from ..recording import blocks as B
from ..recording.info import (
    CYLINDER_CHANNEL,
    EXHAUST_CHANNEL,
    MANIFOLD_CHANNEL,
    AngleAxis,
    RecordingInfo,
    is_motored,
)
from .adc import AdcCorrection
from .angle_domain import angle_steps_deg, angle_stream, keep_block
from .calibration import EncoderCalibration
from .cam import CamConfig, CamState, cam_edges, cam_from_metadata, cam_phase_deg, cam_revolutions
from .coalesce import AnalogRun
from .cycle_store import CyclesOut, CyclesState
from .cycles import CyclesConfig, cycles_flush, cycles_init, cycles_step
from .edges import CounterOrigin, EdgeState, counter_origin_from_metadata, edges_init, edges_step
from .flags import cycle_flags
from .kinematics import CrankGrid, KinematicsState, kinematics_flush, kinematics_init, kinematics_step
from .knock import KNOCK_FIGURES, knock_array
from .metrics import COMBUSTION_FIELDS, FIGURES, MetricsConfig, combustion_classes, cycle_metrics_array
from .misfire import MisfireConfig, MisfireState, misfire_flush, misfire_init, misfire_step
from .pegging import knot_departures_bar
from .pressure import PressureConfig, PressureOut, PressureState, pressure_init, pressure_step
from .revolutions import Revolutions, RevolutionState, revolutions_flush, revolutions_step
from .saturation import SaturationState, adc_rails, saturation_add, window_saturation
from .state import evolve
from .teeth import TeethState, teeth_init, teeth_step
from .tooth_calibration import ToothCalibration
from .tooth_map import frame_shift_deg, kinematics_step_deg, on_adc_time_base, origin_ticks, tooth_mark_table

#: Values of :attr:`PipelineConfig.kind`.
KINDS = ("encoder", "teeth", "angle")


class PressureChannelError(ValueError):
    """The recording's pressure channels do not fit the engine or the pegging method."""


@dataclass(frozen=True)
class PipelineConfig:
    """What the chain needs to know besides the data.

    Parameters
    ----------
    kind : {"encoder", "teeth"}
        ``"encoder"``: counter + ADC blocks -> kinematics, pressure, cycles, metrics;
        ``"teeth"``: tooth + ADC blocks -> kinematics on the tooth pitch grid (6 deg on a
        60-2 wheel), pressure, cycles, metrics; ``"angle"``: the ADC blocks of an angle-domain
        recording on ``angle_axis`` -> pressure, cycles, metrics (no kinematics). Blocks of
        the other kinds are ignored.
    calibration : EncoderCalibration or ToothCalibration, optional
        The mark (``"encoder"``) or tooth (``"teeth"``) angles; None = nominal spacing.
    step_deg : float
        Crank-angle grid step of the pressure grid (and of the encoder path's kinematics), deg.
    geometry : EngineGeometry
        The engine (volumes for IMEP, heat release; nominal firing TDCs).
    with_pressure : bool
        Process the analogue blocks (cylinder pressure). On the tooth path the kinematics
        then waits for the firing TDC; without it the kinematics stays in the frame of
        ``tdc_offset_deg`` (0 = a TDC of cylinder 1, or the reference tooth).
    tdc_offset_deg : float or None
        The reference (the 1 ppr index, or the wheel's first tooth after the gap) lies this
        many crank deg after the firing TDC of cylinder 1 (the engine description's
        ``tdc_offset_deg``, :data:`crankpress.conventions.TDC_OFFSET_CONVENTION`); the encoder
        path adds it to every mark angle, so that every derived angle is in the convention
        frame. None = not known: the tooth path stays in the wheel frame (the encoder path
        takes 0).
    cylinder_tdc_offset_deg : tuple of float, optional
        Per-cylinder correction of the firing TDC: cylinder ``c`` fires at
        ``geometry.firing_tdc_deg[c] + cylinder_tdc_offset_deg[c]`` (None: no correction).
        The correction of cylinder 1 moves the frame itself (0 deg stays its firing TDC).
    skip_tooth_beside_gap : bool
        Tooth path: leave the last tooth before the gap out of the angle map (kinematics
        and pressure). On sampled pickups it is often attenuated or moves from revolution
        to revolution, and as a node it costs ~60x the speed error (docs/importing.md).
    pegging_method : {"auto", "manifold", "polytropic", "two_point", "fixed", "exhaust", "absolute", "none"}
        How the piezo channels are pegged (:class:`~crankpress.process.cycles.CyclesConfig`):
        "auto" = two-BDC pegging on ``p_man`` when recorded, else the polytropic fit;
        "absolute", "none": the pressure as recorded (an absolute sensor, a trace pegged already).
    polytropic_n : float or None
        Exponent of the polytropic fit (None = fitted per cycle).
    intake_bdc_bar : float
        Absolute pressure at intake BDC of ``pegging_method = "fixed"``, bar.
    exhaust_bar : float or None
        Exhaust back pressure (absolute, bar) of ``pegging_method = "exhaust"`` when the
        recording has no exhaust pressure channel ``p_exh``.
    cylinders : tuple of int or None
        The indicated cylinders (1-based), whose channels ``p_cyl<N>`` are read; None =
        every cylinder of the engine (set by :meth:`with_channels`).
    manifold : bool
        Whether the manifold channel ``p_man`` is read (set by :meth:`with_channels`; only
        for ``pegging_method`` "auto" or "manifold").
    cam : CamConfig or None
        Tooth path: the recording's cam signal (:mod:`.cam`), which then decides the cycle
        phase (the firing TDC) instead of the pressure; None = no cam.
    angle_axis : AngleAxis or None
        The crank-angle axis of an angle-domain recording (``kind = "angle"``): where each
        sample lies, at which speed (:class:`~crankpress.recording.info.AngleAxis`).
    adc_rails : (int, int) or None
        The lowest and highest code of the recording's ADC (:func:`.saturation.adc_rails`);
        integer codes at them flag their cycle ``SATURATED``. Default: the int16 limits.
    misfire : bool
        Rate every firing fired or misfired from the kinematics (:mod:`.misfire`, the
        ``MisfireCheck`` blocks; not on the angle path, which has no kinematics).
        :meth:`for_recording` leaves it off on a motored recording (``test_point.mode``
        ``"motored"``): nothing fires there, so there is no firing to rate.

    ``pressure`` and ``cycles``, when given, are used as they are; otherwise
    :meth:`pressure_config` and :meth:`cycles_config` build them from the engine and the
    fields above when the chain starts.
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
    skip_tooth_beside_gap: bool = False
    counters: CounterOrigin = field(default_factory=CounterOrigin)
    pegging_method: str = "auto"
    polytropic_n: float | None = 1.32
    intake_bdc_bar: float = 1.0
    exhaust_bar: float | None = None
    cylinders: tuple | None = None
    manifold: bool = True
    exhaust_channel: bool = False
    cam: CamConfig | None = None
    angle_axis: AngleAxis | None = None
    adc_rails: tuple | None = (-(1 << 15), (1 << 15) - 1)
    misfire: bool = True

    @classmethod
    def for_recording(cls, info: RecordingInfo, *, engine: EngineDescription | None = None,
                      calibration: EncoderCalibration | ToothCalibration | None = None,
                      **overrides: Any) -> PipelineConfig:
        """The chain's settings for a recording: the one constructor every command uses.

        From ``info``: the chain's configuration (its declared kind), the engine (``engine``,
        e.g. an ``--engine`` file, else the recording's, else the built-in defaults: geometry,
        TDC offsets, the ``[pegging]`` table unless ``pegging_method`` is given other than
        "auto"), the counters' origin, and the pressure channels (:meth:`with_channels`). The
        tooth path processes pressure when the recording has ADC data and leaves the tooth
        beside the gap out of the angle map when the recording's source declares its edge
        unreliable (:attr:`RecordingInfo.skip_tooth_beside_gap`). The angle path takes the
        recording's angle axis (:attr:`RecordingInfo.angle_axis`). A motored recording
        (``test_point.mode = "motored"``) has no misfire stage: no cylinder fires.

        Parameters
        ----------
        info : RecordingInfo
        engine : EngineDescription, optional
            Overrides the recording's engine.
        calibration : EncoderCalibration or ToothCalibration, optional
            Without one, an encoder recording's marks are taken as exactly ``360 / ppr`` deg apart,
            ``ppr`` its ``sensors.encoder.ppr`` (360 when it does not say).
        **overrides
            Further :class:`PipelineConfig` fields (``step_deg``, ``pegging_method``,
            ``polytropic_n``, ``tdc_offset_deg`` ...); they win over the above.

        Raises
        ------
        ValueError
            The recording has no raw crank topics (and ``kind`` is not given).
        PressureChannelError
            Its channels do not fit the engine or the pegging method (names the file).
        """

        desc = engine if engine is not None else info.engine
        kind = overrides.pop("kind", None) or info.chain
        if kind == "encoder" and calibration is None:  # uncalibrated: the marks of the recording's encoder
            from .calibration import encoder_ppr

            ppr = encoder_ppr(info.metadata)
            if ppr is not None and ppr != 360:  # 360: None, the chain's nominal table (pipeline_init)
                calibration = EncoderCalibration.nominal(ppr)
        peg = desc.pegging or {}
        method = overrides.pop("pegging_method", "auto")
        if method == "auto" and peg.get("method"):
            method = peg["method"]
        fields: dict[str, Any] = {
            "kind": kind, "calibration": calibration, "geometry": desc.geometry, "pegging_method": method,
            "tdc_offset_deg": desc.tdc_offset_deg,
            "cylinder_tdc_offset_deg": desc.cylinder_tdc_offset_deg,
            "counters": counter_origin_from_metadata(info.metadata), "adc_rails": adc_rails(info.metadata),
            "misfire": not is_motored(info.test_point)}
        fields.update({k: peg[k] for k in ("intake_bdc_bar", "polytropic_n", "exhaust_bar") if k in peg})
        if kind == "teeth":
            fields.update(with_pressure=info.has_adc, skip_tooth_beside_gap=info.skip_tooth_beside_gap,
                          cam=cam_from_metadata(info.metadata))
        elif kind == "angle":  # its axis is in the convention frame (the mapping's zero): the TDC is known
            fields.update(angle_axis=info.angle_axis, tdc_offset_deg=0.0)
        fields.update(overrides)
        if kind == "angle" and fields["angle_axis"] is not None:  # the grid never finer than the file's samples
            fields["step_deg"] = angle_steps_deg(fields["angle_axis"], fields.get("step_deg", cls.step_deg),
                                                 PressureConfig.fine_step_deg)[1]
        cfg = cls(**fields)
        if info.analog_channels and cfg.with_pressure:
            try:
                cfg = cfg.with_channels(info.analog_channels)
            except PressureChannelError as e:
                raise PressureChannelError(f"{info.name}: {e}") from None
        return cfg

    def with_channels(self, channels: Iterable[str]) -> PipelineConfig:
        """This config with the pressure and cycle settings for the recorded analogue
        ``channels``: every ``p_cyl<N>`` in cylinder order (the indicated cylinders, any
        subset of the engine's), ``p_man`` if present, and the pegging method resolved
        ("auto" -> "manifold" with ``p_man``, else "polytropic").

        Raises
        ------
        PressureChannelError
            No ``p_cyl<N>``, a cylinder the engine does not have, or ``pegging_method =
            "manifold"`` without ``p_man``.
        """
        names = list(channels)
        n = self.geometry.n_cylinders
        found = sorted((int(m.group(1)), name) for name in names if (m := CYLINDER_CHANNEL.match(name)))
        if not found:
            raise PressureChannelError(f"no cylinder pressure channel among {names}: expected p_cyl<N> "
                                       f"(N = 1..{n}), e.g. p_cyl1")
        extra = [name for c, name in found if c > n]
        if extra:
            raise PressureChannelError(f"channel {extra[0]}: the engine has {n} cylinders (p_cyl1..p_cyl{n}); "
                                       f"give the engine's cylinder count or rename the channel")
        has_man = MANIFOLD_CHANNEL in names
        method = self.pegging_method
        if method == "auto":
            method = "manifold" if has_man else "polytropic"
        elif method == "manifold" and not has_man:
            raise PressureChannelError(f"--pegging manifold needs the manifold pressure channel {MANIFOLD_CHANNEL}, "
                                       f"which is not recorded (channels: {names}); use polytropic or fixed")
        has_exh = EXHAUST_CHANNEL in names
        if method == "exhaust" and not has_exh and self.exhaust_bar is None:
            raise PressureChannelError(f"--pegging exhaust needs the exhaust back pressure, and there is no exhaust "
                                       f"pressure channel {EXHAUST_CHANNEL} (channels: {names}); give exhaust_bar "
                                       f"(bar absolute) in the [pegging] table of an engine description (--engine "
                                       f"FILE)")
        return replace(self, cylinders=tuple(c for c, _ in found), manifold=method == "manifold",
                       pegging_method=method, exhaust_channel=method == "exhaust" and has_exh)

    def pressure_config(self) -> PressureConfig:
        """The pressure stage's settings: ``pressure`` if given, else the channels of the
        indicated cylinders (and ``p_man`` if read) on the ``step_deg`` grid."""
        if self.pressure is not None:
            return self.pressure
        cyl = self.cylinders if self.cylinders is not None else range(1, self.geometry.n_cylinders + 1)
        fine_step_deg = PressureConfig.fine_step_deg if self.angle_axis is None else \
            angle_steps_deg(self.angle_axis, self.step_deg, PressureConfig.fine_step_deg)[0]  # its samples if coarser
        return PressureConfig(cylinder_channels=tuple(f"p_cyl{c}" for c in cyl), grid_step_deg=self.step_deg,
                              fine_step_deg=fine_step_deg,
                              manifold_channel=MANIFOLD_CHANNEL if self.manifold and self.pegging_method in
                              ("auto", "manifold") else
                              EXHAUST_CHANNEL if self.exhaust_channel and self.pegging_method == "exhaust" else None)

    def cycles_config(self) -> CyclesConfig:
        """The cycle stage's settings: ``cycles`` if given, else from the engine, the
        indicated cylinders and the pegging options."""
        if self.cycles is not None:
            return self.cycles
        return CyclesConfig(firing_tdc_deg=self.firing_tdc_deg, pegging_method=self.pegging_method,
                            polytropic_n=self.polytropic_n, intake_bdc_bar=self.intake_bdc_bar,
                            exhaust_bar=self.exhaust_bar, exhaust_from_channel=self.exhaust_channel,
                            geometry=self.geometry, cylinders=self.cylinders,
                            phase_from="cam" if self.kind == "teeth" and self.cam is not None else "pressure")

    def misfire_config(self) -> MisfireConfig:
        """The misfire stage's settings: the engine's corrected firing TDCs."""
        return MisfireConfig(firing_tdc_deg=self.firing_tdc_deg)

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"PipelineConfig.kind must be one of {KINDS}, got {self.kind!r}")
        if (self.kind == "angle") != (self.angle_axis is not None):
            raise ValueError("PipelineConfig: kind 'angle' and angle_axis go together "
                             "(the axis of an angle-domain recording)")
        frame_shift_deg(self.tdc_offset_deg)  # a finite angle or None
        if self.pegging_method not in PEGGING_METHODS:
            raise ValueError(f"pegging method must be one of {', '.join(PEGGING_METHODS)}, "
                             f"got {self.pegging_method!r}")
        corr = self.cylinder_tdc_offset_deg
        if corr is not None and len(corr) != self.geometry.n_cylinders:
            raise ValueError(f"cylinder_tdc_offset_deg has {len(corr)} entries, the engine has "
                             f"{self.geometry.n_cylinders} cylinders")

    @property
    def index_angle_deg(self) -> float:
        """Convention-frame angle of the index edge, deg (what the encoder path adds to every
        mark angle; :func:`crankpress.engine_description.index_angle_deg`)."""
        return index_angle_deg(self.tdc_offset_deg, self.cylinder_tdc_offset_deg)

    @property
    def firing_tdc_deg(self) -> tuple:
        """Corrected firing TDC of every cylinder in the convention frame, deg."""
        return corrected_firing_tdc_deg(self.geometry.firing_tdc_deg, self.cylinder_tdc_offset_deg)

    def encoder_calibration(self) -> EncoderCalibration | None:
        """:attr:`calibration` as the encoder path takes it.

        Raises
        ------
        TypeError
            It is a tooth calibration (a table of the other path).
        """
        if isinstance(self.calibration, ToothCalibration):
            raise TypeError(f"the encoder path takes an encoder calibration, not a tooth calibration "
                            f"({self.calibration.source})")
        return self.calibration

    def tooth_calibration(self) -> ToothCalibration | None:
        """:attr:`calibration` as the tooth path takes it.

        Raises
        ------
        TypeError
            It is an encoder calibration (a table of the other path).
        """
        if isinstance(self.calibration, EncoderCalibration):
            raise TypeError(f"the tooth path takes a tooth calibration, not an encoder calibration "
                            f"({self.calibration.source})")
        return self.calibration


@dataclass(frozen=True)
class PipelineState:
    config: PipelineConfig
    edges: EdgeState
    revs: RevolutionState
    kin: KinematicsState | None  # tooth path: None until the first ToothBlock tells the wheel
    pressure: PressureState | None
    cycles: CyclesState | None
    held: tuple = ()  # CrankGrid pieces waiting for the firing TDC
    reported_excluded: int = 0
    teeth: TeethState | None = None
    tooth_origin: int | None = None  # ticks from ADC sample 0 to the first tooth
    cam: CamState | None = None  # tooth path with a cam: its edges until the phase is decided
    angle_blocks: tuple = ()  # angle path: the analogue blocks, processed at the end (pipeline_flush)
    last_tdc: tuple = ()  # (cylinder, firing TDC deg, time s) of each cylinder's latest cycle (the Pmax rule's speed)
    combustion_reference: tuple = ()  # (cylinder, heat ratios) of the latest fired cycles (metrics.combustion_classes)
    saturation: SaturationState | None = None  # the raw blocks the cycles to come need (their saturation)
    misfire: MisfireState | None = None  # the misfire stage, fed with the kinematics released


def _pressure_stages(cfg: PipelineConfig, calibration: EncoderCalibration | None,
                     timebase_hz: float) -> tuple[PressureState, CyclesState]:
    pcfg = cfg.pressure_config()
    cyc_cfg = cfg.cycles_config()
    return pressure_init(calibration, pcfg, timebase_hz), cycles_init(cyc_cfg, pcfg.fine_step_deg, pcfg.grid_step_deg)


def pipeline_init(config: PipelineConfig | None = None, timebase_hz: float = 80e6) -> PipelineState:
    """Fresh state of the whole chain."""
    cfg = config or PipelineConfig()
    pressure = cycles = None
    if cfg.kind == "angle":  # everything at the end, once the whole axis is there (pipeline_flush)
        return PipelineState(cfg, EdgeState(), RevolutionState(), None, None, None)
    if cfg.kind == "teeth":  # the wheel (teeth, gap, timer) is known from the first ToothBlock
        if cfg.with_pressure:  # its tooth angles and timer too: set then (samples may come first)
            pressure, cycles = _pressure_stages(cfg, None, timebase_hz)
        return PipelineState(cfg, EdgeState(), RevolutionState(), None, pressure, cycles,
                             cam=CamState() if cfg.cam is not None else None, misfire=_misfire_init(cfg))
    cal = cfg.encoder_calibration()
    ppr = cal.ppr if cal is not None else 360
    marks = _marks_in_frame(cal, ppr, cfg.index_angle_deg)
    kin = kinematics_init(marks, ppr=ppr, step_deg=cfg.step_deg, timebase_hz=timebase_hz)
    if cfg.with_pressure:
        pressure, cycles = _pressure_stages(cfg, marks, timebase_hz)
    return PipelineState(cfg, edges_init(cfg.counters), RevolutionState(ppr=ppr), kin, pressure, cycles,
                         misfire=_misfire_init(cfg))


def _misfire_init(cfg: PipelineConfig) -> MisfireState | None:
    return misfire_init(cfg.misfire_config()) if cfg.misfire else None


def _marks_in_frame(calibration: EncoderCalibration | None, ppr: int, index_deg: float) -> EncoderCalibration:
    """The mark table with the index edge at ``index_deg`` (the one place the TDC offset enters
    the encoder path: every node ``360 r + mark_deg[k]`` then lies in the convention frame,
    up to the 0/360 deg firing-TDC decision)."""
    cal = calibration if calibration is not None else EncoderCalibration.nominal(ppr)
    if index_deg == 0.0:
        return cal
    return dataclasses.replace(cal, mark_deg=cal.mark_deg + index_deg)


#: The warning of a run with neither pressure nor a cam (a tooth wheel or an encoder alone): its
#: 0 deg is taken as a firing TDC of cylinder 1, which is as likely the gas-exchange TDC.
PHASE_GUESSED = ("the cycle phase is not known (no cylinder pressure and no cam with edge_deg): the kinematics "
                 "take the reference's TDC of cylinder 1 as its firing TDC, right or 360 deg off, and so the "
                 "misfire table's cylinders (a cylinder's firings may be those of the cylinder 360 deg from it); "
                 "map a cam ([edges.cam] or [sampled.cam] with edge_deg) or a cylinder's pressure to decide it")


def _phase(state: PipelineState) -> float | None:
    if state.cycles is None:  # without pressure: the cam's phase, else the trigger is taken as the firing TDC
        return state.cam.phase_deg if state.cam is not None else 0.0
    return state.cycles.phase_deg


def _cam_step(state: PipelineState, out: list, block: B.CounterBlock | None = None,
              revs: Revolutions | None = None) -> PipelineState:
    """Feed the cam's edges or the tooth path's revolutions to the cam (:mod:`.cam`); once it
    decides the phase, hand it to the cycle stage, which cuts the cycles it holds (into ``out``)."""
    cam, cam_cfg = state.cam, state.config.cam
    assert cam is not None and cam_cfg is not None  # called only with a cam
    if cam.phase_deg is not None:
        return state
    if block is not None:
        cam = cam_edges(cam, block)
    if revs is not None:
        cam = cam_revolutions(cam, revs)
    if state.kin is not None and state.teeth is not None and state.teeth.timer_hz is not None:
        cam = cam_phase_deg(cam, cam_cfg, state.kin.mark_deg, state.teeth.timer_hz)
    state = evolve(state, cam=cam)
    if cam.phase_deg is not None:
        assert cam.theta_deg is not None  # set with the phase
        seen = (cam.theta_deg + cam.phase_deg) % 720.0
        out.append(B.Marker(0.0, "cycle_phase", f"cycle phase from the cam: its edge at {seen:.1f} deg after the "
                            f"firing TDC of cylinder 1 (edge_deg = {cam_cfg.edge_deg:g})",
                            "/derived/kinematics", {"phase_deg": f"{cam.phase_deg:g}", "edge_deg": f"{seen:.2f}"}))
    if cam.phase_deg is not None and state.cycles is not None and state.cycles.phase_deg is None:
        c_state, c_out = cycles_step(evolve(state.cycles, phase_deg=cam.phase_deg), PressureOut())
        state = evolve(state, cycles=c_state)
        state = _cycle_outputs(state, c_out, out)
    return state


def _kinematics_block(grid: CrankGrid, offset_deg: float) -> B.Kinematics:
    return B.Kinematics(grid.segment, grid.first_index, grid.step_deg, offset_deg, grid.t_s, grid.omega_rad_s,
                        grid.alpha_rad_s2, grid.omega_raw_rad_s, grid.alpha_raw_rad_s2, float(grid.t_s[0]))


def _release_kinematics(state: PipelineState, new: list, out: list) -> PipelineState:
    held = state.held + tuple(new)
    phase = _phase(state)
    if phase is None:
        return evolve(state, held=held)
    blocks = [_kinematics_block(g, phase) for g in held]
    out.extend(blocks)
    if state.misfire is not None and blocks:
        mf = state.misfire
        for b in blocks:
            mf, checks = misfire_step(mf, b)
            out.extend(checks)
        return evolve(state, held=(), misfire=mf)
    return evolve(state, held=())


def _sample_step_deg(ccs: Sequence, last_tdc: tuple, sample_rate_hz: float) -> tuple[np.ndarray | None, tuple]:
    """The crank angle between two ADC samples at each cycle's speed (deg; NaN where not known),
    for the Pmax rule (:func:`.metrics.cycle_metrics_array`), and the new ``last_tdc``. The speed
    is that from the firing TDC of the same cylinder's previous cycle to the cycle's own: the
    same whatever blocks the data came in (the first cycle of a cylinder has none)."""
    last = {c: (deg, t) for c, deg, t in last_tdc}
    step = np.full(len(ccs), np.nan)
    for j, cc in enumerate(ccs):
        prev = last.get(cc.cylinder)
        if prev is not None and cc.firing_tdc_deg > prev[0] and cc.t_firing_tdc_s > prev[1] and sample_rate_hz > 0:
            step[j] = (cc.firing_tdc_deg - prev[0]) / (cc.t_firing_tdc_s - prev[1]) / sample_rate_hz
        last[cc.cylinder] = (cc.firing_tdc_deg, cc.t_firing_tdc_s)
    return (step if ccs else None), tuple((c, *v) for c, v in sorted(last.items()))


def _cycle_outputs(state: PipelineState, cyc_out: CyclesOut, out: list) -> PipelineState:
    """The derived blocks of a cycles step into ``out``; the state with the cycles' firing TDCs."""
    cfg = state.config
    for ec in cyc_out.engine_cycles:
        t0 = float(ec.t_s[0])
        out.append(B.CylinderPressure(ec.cycle, float(ec.theta_deg[0]), cfg.step_deg, ec.p_cyl_bar, t0))
        out.append(B.MergedPressure(ec.cycle, float(ec.theta_deg[0]), cfg.step_deg, ec.p_bar, t0))
    ccs = cyc_out.cylinder_cycles
    peg_drift_bar = (state.cycles.config if state.cycles is not None else cfg.cycles_config()).peg_drift_bar
    departures = knot_departures_bar(np.array([cc.offset_bar for cc in ccs])) if ccs else np.zeros(0)
    flags = cycle_flags(ccs, cfg.metrics or MetricsConfig(), cfg.tdc_offset_deg is not None, peg_drift_bar,
                        departures)
    # columns (metrics.FIGURES): pmax, theta_pmax, imep net, imep gross, pmep, mfb10, mfb50, mfb90, pmax sample (, heat)
    fs = state.pressure.sample_rate_hz if state.pressure is not None else 0.0
    sample_step, last_tdc = _sample_step_deg(ccs, state.last_tdc, fs)
    fig = cycle_metrics_array(ccs, cfg.geometry, cfg.metrics, cyc_out.fine_runs, sample_step)
    classes, reference = combustion_classes(fig, [cc.cylinder for cc in ccs], state.combustion_reference, cfg.metrics)
    figures = fig.tolist()
    k_comb = [FIGURES.index(f) for f in COMBUSTION_FIELDS]
    knock = knock_array(ccs, cfg.geometry, None, cyc_out.fine_runs, fs).tolist()
    sat, channel = state.saturation, dict(zip(cfg.cycles_config().indicated, cfg.pressure_config().cylinder_channels))
    saturation = window_saturation(sat, [channel[cc.cylinder] for cc in ccs], np.array([cc.t_start_s for cc in ccs]),
                                   np.array([cc.t_end_s for cc in ccs]), fs).tolist()
    rows = list(zip(ccs, figures, flags, classes, knock, saturation, departures.tolist()))
    # in firing order: a cylinder-cycle is complete when its window ends, its firing TDC + 360 deg, so the
    # stream comes out in time order however the raw data were cut into blocks (a cycles step holds each
    # cylinder's cycles together)
    rows.sort(key=lambda row: (row[0].firing_tdc_deg, row[0].cylinder))
    for cc, m, fl, cls, kn, clipped, dep in rows:
        out.append(B.CycleMetrics(cycle=cc.cycle, cylinder=cc.cylinder, firing_tdc_deg=cc.firing_tdc_deg,
                                  pmax_bar=m[0], theta_pmax_deg=m[1], imep_net_bar=m[2], imep_gross_bar=m[3],
                                  pmep_bar=m[4], mfb10_deg=m[5], mfb50_deg=m[6], mfb90_deg=m[7],
                                  time_s=cc.t_firing_tdc_s, pmax_sample_bar=m[8],
                                  flags=int(fl | (B.CycleFlag.SATURATED if clipped > 0.0 else 0)),
                                  saturation_fraction=clipped,
                                  **{f: m[k] for f, k in zip(COMBUSTION_FIELDS, k_comb)},
                                  combustion=int(cls), peg_offset_bar=float(cc.offset_bar[1]),
                                  peg_departure_bar=dep,
                                  **dict(zip(KNOCK_FIGURES, kn))))
    if sat is not None and ccs and fs > 0:  # a later window starts after the latest start of these
        latest = max(cc.t_start_s for cc in ccs)
        if latest == latest:
            state = evolve(state, saturation=sat.prune(int(latest * fs) - 1))
    for sk in cyc_out.skipped:
        what = f"cycle {sk.cycle}" + (f" cylinder {sk.cylinder}" if sk.cylinder else "")
        out.append(B.Marker(0.0, B.SKIPPED_CYCLE, f"{what}: {sk.reason}", "/derived/cycles",
                            {"cycle": str(sk.cycle), "cylinder": str(sk.cylinder)}))
    if reference != state.combustion_reference:
        state = evolve(state, combustion_reference=reference)
    return evolve(state, last_tdc=last_tdc) if last_tdc != state.last_tdc else state


def pipeline_step(state: PipelineState, block: object) -> tuple[PipelineState, list]:
    """Feed one raw block; return the new state and the derived blocks now complete."""
    out: list = []
    changes: dict[str, Any] = {}
    item: B.AnalogBlock | AnalogRun | Revolutions
    if state.config.kind == "angle":
        if isinstance(block, (B.AnalogBlock, AnalogRun)):
            state = evolve(state, angle_blocks=state.angle_blocks + (block,))
        return state, out
    if state.config.kind == "teeth":
        if isinstance(block, B.ToothBlock):
            state, item, grids = _tooth_step(state, block, out)
            if not len(item):
                return state, out
        elif isinstance(block, (B.AnalogBlock, AnalogRun)):
            grids, item = [], block
        elif (isinstance(block, B.CounterBlock) and state.cam is not None and state.config.cam is not None
              and block.channel == state.config.cam.channel):
            state = _cam_step(state, out, block=block)
            if state.held:
                state = _release_kinematics(state, [], out)
            return state, out
        else:
            return state, out
    elif isinstance(block, B.CounterBlock):
        edges_state, edges = edges_step(state.edges, block)
        revs_state, revs = revolutions_step(state.revs, edges)
        if not len(revs):
            return evolve(state, edges=edges_state, revs=revs_state), out
        changes.update(edges=edges_state, revs=revs_state)
        grids = _encoder_revolutions(state, revs, edges.timebase_hz, changes, out)
        item = revs
    elif isinstance(block, (B.AnalogBlock, AnalogRun)):
        grids, item = [], block
    else:
        return state, out
    return _downstream(state, item, grids, changes, out)


def _encoder_revolutions(state: PipelineState, revs: Revolutions, timebase_hz: float, changes: dict,
                         out: list) -> list[CrankGrid]:
    """Markers of the excluded revolutions, and the kinematics of ``revs`` (into ``changes``)."""
    if revs.reasons:
        where = {int(r): i for i, r in enumerate(revs.index)}
        for r, reason in revs.reasons:
            out.append(B.Marker(float(revs.start_ticks[where[r]] / timebase_hz),
                                "excluded_revolution", f"revolution {r}: {reason}", "/raw/encoder/deg",
                                {"revolution": str(r)}))
    assert state.kin is not None  # the encoder path's kinematics start in pipeline_init
    kin_state, grids = kinematics_step(state.kin, revs)
    changes["kin"] = kin_state
    return grids


def _downstream(state: PipelineState, item: B.AnalogBlock | AnalogRun | Revolutions, grids: list,
                changes: dict, out: list) -> tuple[PipelineState, list]:
    """Pressure and cycles of ``item``, then the kinematics ``grids`` released; ``changes``
    (the states of the stages before) are applied."""
    if state.pressure is not None:
        pressure = state.pressure
        if isinstance(item, (B.AnalogBlock, AnalogRun)):
            state = evolve(state, saturation=saturation_add(state.saturation, item, state.config.adc_rails))
        p_state, p_out = pressure_step(pressure, item)
        changes["pressure"] = p_state
        if p_out.fine:
            assert state.cycles is not None  # started with the pressure stage
            c_state, c_out = cycles_step(state.cycles, p_out)
            changes["cycles"] = c_state
            state = evolve(state, **changes)
            changes = {}
            state = _cycle_outputs(state, c_out, out)
    if changes:
        state = evolve(state, **changes)
    if grids or state.held:
        state = _release_kinematics(state, grids, out)
    return state, out


def _tooth_step(state: PipelineState, block: B.ToothBlock,
                out: list) -> tuple[PipelineState, Revolutions, list[CrankGrid]]:
    """The teeth stage and kinematics of the tooth path: (state, revolutions on the ADC
    time base, new kinematics grids); the excluded revolutions' markers go to ``out``."""
    cfg = state.config
    teeth_state, kin, origin = state.teeth, state.kin, state.tooth_origin
    if teeth_state is None:
        wheel = block.wheel
        teeth_state = teeth_init(wheel=wheel)
        table = tooth_mark_table(cfg.tooth_calibration(), block.teeth, block.missing,
                                 None if cfg.tdc_offset_deg is None else cfg.index_angle_deg, wheel)
        if cfg.skip_tooth_beside_gap:  # no node for it: Revolutions.runs drops marks without an angle
            table = EncoderCalibration(mark_deg=np.where(np.arange(table.ppr) == table.ppr - 1, np.nan,
                                                         table.mark_deg), source=table.source)
        kin = kinematics_init(table, ppr=table.ppr, step_deg=kinematics_step_deg(block.teeth),
                              timebase_hz=block.timer_hz)
        if state.pressure is not None:
            state = evolve(state, pressure=evolve(state.pressure, mark_deg=table.mark_deg,
                                                  timebase_hz=float(block.timer_hz)))
    if origin is None and len(block):
        origin = origin_ticks(block.time_s, block.timer_hz)
    teeth_state, revs = teeth_step(teeth_state, block)
    out.extend(B.Marker(block.time_s, "excluded_revolution", f"revolution {r}: {reason}",
                        f"/raw/teeth/{block.channel}", {"revolution": str(r)}) for r, reason in revs.reasons)
    revs = on_adc_time_base(revs, origin or 0)
    assert kin is not None  # started at the first ToothBlock above
    kin, grids = kinematics_step(kin, revs)
    state = evolve(state, teeth=teeth_state, kin=kin, tooth_origin=origin)
    if state.cam is not None:
        state = _cam_step(state, out, revs=revs)
    return state, revs, grids


def pipeline_flush(state: PipelineState) -> tuple[PipelineState, list]:
    """End of the record: finish every stage."""
    out: list = []
    if state.config.kind == "angle":
        return _angle_flush(state)
    if state.kin is None:  # tooth path without a single ToothBlock
        return state, out
    if state.teeth is not None and not state.teeth.synced:
        out.append(B.Marker(0.0, "no_revolution", f"the tooth wheel ({state.teeth.crank_wheel.name}) never "
                            "synchronised: no gap where the gap flag and the interval ratio agree, so no revolution "
                            "and nothing derived", "/derived/kinematics"))
    if state.config.kind == "encoder":  # the marks after the last index
        revs_state, revs = revolutions_flush(state.revs)
        if len(revs):
            changes: dict[str, Any] = {"revs": revs_state}
            grids = _encoder_revolutions(state, revs, state.kin.timebase_hz, changes, out)
            state, out = _downstream(state, revs, grids, changes, out)
    assert state.kin is not None  # checked above; the stages after it do not end it
    kin_state, grids = kinematics_flush(state.kin)
    state = evolve(state, kin=kin_state)
    if state.cycles is not None:
        c_state, c_out = cycles_flush(state.cycles)
        state = evolve(state, cycles=c_state)
        state = _cycle_outputs(state, c_out, out)
    if _phase(state) is None and (state.held or grids):
        cam = " (no cam edge inside a valid revolution)" if state.cam is not None else ""
        if state.config.kind == "encoder" or state.cycles is None or (state.pressure is not None
                                                                       and state.pressure.col):
            # (no samples at all: a wheel alone)
            out.append(B.Marker(0.0, "no_firing_tdc",
                                f"the firing TDC was never decided{cam}; kinematics left in the trigger frame",
                                "/derived/kinematics"))
        if state.cycles is not None:
            state = evolve(state, cycles=evolve(state.cycles, phase_deg=0.0))
        else:
            assert state.cam is not None  # _phase is None without the cycle stage only while the cam waits
            state = evolve(state, cam=evolve(state.cam, phase_deg=0.0))
    state = _release_kinematics(state, grids, out)
    if state.cycles is None and state.cam is None and state.kin is not None and state.kin.segment >= 0:
        out.append(B.Marker(0.0, "no_firing_tdc", PHASE_GUESSED, "/derived/kinematics"))
    if state.misfire is not None:
        mf, checks = misfire_flush(state.misfire)
        out.extend(checks)
        state = evolve(state, misfire=mf)
    return state, out


def _angle_flush(state: PipelineState) -> tuple[PipelineState, list]:
    """The angle path: the recorded cycles (extended periodically, :mod:`.angle_domain`) through
    pressure -> cycles -> metrics with the phase of the declared axis; the blocks of the
    firings in the file, on its time axis."""
    cfg = state.config
    axis = cfg.angle_axis
    assert axis is not None  # __post_init__: kind "angle" has its axis
    if not state.angle_blocks:
        return state, []
    block, revs, phase_deg, timebase_hz, shift_s = angle_stream(axis, list(state.angle_blocks))
    pcfg = cfg.pressure_config()
    pressure = pressure_init(None, pcfg, timebase_hz)
    cycles = cycles_init(replace(cfg.cycles_config(), phase_deg=phase_deg), pcfg.fine_step_deg, pcfg.grid_step_deg)
    state = evolve(state, pressure=pressure, cycles=cycles, angle_blocks=(),
                   saturation=saturation_add(None, block, cfg.adc_rails))
    out: list = []
    for item in (block, revs):
        assert state.pressure is not None  # set above
        p_state, p_out = pressure_step(state.pressure, item)
        state = evolve(state, pressure=p_state)
        if p_out.fine:
            assert state.cycles is not None  # set above
            c_state, c_out = cycles_step(state.cycles, p_out)
            state = evolve(state, cycles=c_state)
            state = _cycle_outputs(state, c_out, out)
    assert state.cycles is not None
    c_state, c_out = cycles_flush(state.cycles)
    state = evolve(state, cycles=c_state)
    state = _cycle_outputs(state, c_out, out)
    cyl = cfg.cycles_config().indicated
    kept = (keep_block(b, axis, cfg.firing_tdc_deg, cyl, shift_s) for b in out)
    return state, [b for b in kept if b is not None]


def run(blocks: Iterable[object], config: PipelineConfig | None = None,
        listeners: Sequence[Callable[[B.Block], object]] = ()) -> Iterator[B.Block]:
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
    Derived blocks (Kinematics, MisfireCheck, CylinderPressure, MergedPressure, CycleMetrics, Marker).
    """
    state = pipeline_init(config)
    for block in blocks:
        state, out = pipeline_step(state, block)
        yield from _emit(out, listeners)
    state, out = pipeline_flush(state)
    yield from _emit(out, listeners)


def _emit(out: list, listeners: Sequence[Callable[[B.Block], object]]) -> list:
    for d in out:
        for listener in listeners:
            listener(d)
    return out


class LivePipeline:
    """The chain as a recorder listener, pushed one raw block at a time (``record --process``).

    The same :func:`pipeline_step` / :func:`pipeline_flush` as :func:`run`, and the same
    correction of the analogue blocks as the offline read (:meth:`AdcCorrection.correct
    <crankpress.process.adc.AdcCorrection.correct>`), so the derived blocks equal those of
    processing the finished file.

    Parameters
    ----------
    config : PipelineConfig
    sinks : sequence of callables
        Each gets every derived block as soon as it is complete (a derived-file
        recorder's ``write``, a viewer listener, ...).
    adc : AdcCorrection, optional
        What the chain takes differently from the recording's ADC metadata (the channel scalings
        of an engine description's ``[sensors]``, :func:`~crankpress.process.adc.adc_correction`);
        the raw blocks the recorder writes are not changed.

    Attributes
    ----------
    counts : dict
        Derived blocks handed on so far, by type name.
    """

    def __init__(self, config: PipelineConfig, sinks: Iterable[Callable[[B.Block], object]] = (),
                 adc: AdcCorrection | None = None) -> None:
        self.state = pipeline_init(config)
        self.sinks = list(sinks)
        self.adc = adc
        self.counts: dict[str, int] = {}

    def _hand_on(self, out: list) -> None:
        for d in _emit(out, self.sinks):
            name = type(d).__name__
            self.counts[name] = self.counts.get(name, 0) + 1

    def __call__(self, block: object) -> None:
        """Feed one raw block (the recorder calls this for every block it writes)."""
        if self.adc is not None:
            block = self.adc.correct(block)
        self.state, out = pipeline_step(self.state, block)
        self._hand_on(out)

    def finish(self) -> None:
        """End of the recording: flush every stage."""
        self.state, out = pipeline_flush(self.state)
        self._hand_on(out)
