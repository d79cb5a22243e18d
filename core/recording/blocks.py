"""Typed blocks: the unit of data that sources yield and the recorder writes.

Raw blocks hold values exactly as acquired (counter values in ticks, ADC codes);
nothing is converted on the way in, so any recording can be reprocessed later.
Ground-truth blocks (``Truth*``) exist only in simulated recordings, under /truth/.

Every block carries ``time_s``: the acquisition time of its first value in seconds
since the recording's start trigger; the recorder turns it into MCAP ``log_time``.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

import numpy as np

from ..wheel import Wheel


class CounterKind(enum.IntEnum):
    """What the values of a counter block are."""

    #: Latched value of a free-running counter at each rising edge (wraps at 2**bits).
    EDGE_TIMESTAMP = 1
    #: Ticks between consecutive rising edges (period measurement).
    PERIOD = 2


@dataclass(frozen=True, eq=False)
class CounterBlock:
    """Consecutive rising edges of one encoder pulse train, as the counter reports them.

    Attributes
    ----------
    channel : str
        Pulse-train name, e.g. ``"rev"`` (1 ppr) or ``"deg"`` (360 ppr).
    kind : CounterKind
        Edge timestamps or periods.
    timebase_hz : float
        Counter clock frequency, Hz (80 MHz on the reference test bed).
    bits : int
        Counter width; values wrap modulo ``2**bits``.
    first_edge : int
        Sequence number of the first edge in this block (0 = the start trigger), so a
        reader can detect lost blocks.
    ticks : ndarray of uint32, shape (n,)
        Counter values.
    time_s : float
        Time of the first edge, s since the start trigger (approximate, for indexing).
    """

    channel: str
    kind: CounterKind
    timebase_hz: float
    bits: int
    first_edge: int
    ticks: np.ndarray
    time_s: float

    def __len__(self) -> int:
        return int(self.ticks.shape[0])


@dataclass(frozen=True, eq=False)
class AnalogChannel:
    """Description of one ADC channel: how codes become physical values.

    ``value = (code * volts_per_code + volts_offset) * unit_per_volt + unit_offset``.
    For a piezo (charge amplifier) channel ``unit_offset`` is 0 and the value is only
    relative: the absolute level is found by pegging. For float samples (a scaled DAQ
    channel, a text export) the sample is the "code": ``volts_per_code = 1`` and
    ``volts_offset = 0`` when the samples are volts, and ``unit_per_volt = 1``,
    ``unit_offset = 0`` too when they are already in ``unit``.
    """

    name: str
    unit: str
    volts_per_code: float
    volts_offset: float
    unit_per_volt: float
    unit_offset: float
    sensor: str = ""


@dataclass(frozen=True, eq=False)
class AnalogBlock:
    """Simultaneously sampled ADC codes (or float samples) of several channels on the ADC's
    own time base.

    Attributes
    ----------
    channels : tuple of AnalogChannel
        One per column of ``codes``.
    sample_rate_hz : float
        Nominal sample rate per channel, Hz.
    first_sample : int
        Index of the first row since the start trigger (row 0 is taken at the trigger).
    codes : ndarray of int16, float32 or float64, shape (n, n_channels)
        Raw ADC codes, row-major (interleaved as the ADC delivers them); or, for a source
        that delivers scaled values, those values as float32/float64 (format version 2),
        converted by the channels' scalings like codes.
    time_s : float
        ``first_sample / sample_rate_hz``.
    """

    channels: tuple
    sample_rate_hz: float
    first_sample: int
    codes: np.ndarray
    time_s: float

    def __len__(self) -> int:
        return int(self.codes.shape[0])

    def channel_index(self, name: str) -> int:
        """Column of the channel called ``name``."""
        for i, ch in enumerate(self.channels):
            if ch.name == name:
                return i
        names = ", ".join(ch.name for ch in self.channels)
        raise KeyError(f"no analogue channel {name!r}; the block has: {names}")

    def values(self, name: str) -> np.ndarray:
        """Physical values (float64, the channel's unit) of channel ``name``."""
        i = self.channel_index(name)
        ch = self.channels[i]
        volts = self.codes[:, i].astype(np.float64) * ch.volts_per_code + ch.volts_offset
        return volts * ch.unit_per_volt + ch.unit_offset


@dataclass(frozen=True, eq=False)
class Setpoint:
    """Test-bed set point in force from ``time_s`` on."""

    time_s: float
    speed_rpm: float
    load_nm: float
    mode: str = "test_point"  # "test_point" or "coast_down"


@dataclass(frozen=True, eq=False)
class TruthKinematics:
    """Simulator ground truth of the crank on a uniform true-angle grid.

    Sample ``i`` is at crank angle ``theta0_deg + i * step_deg`` (convention frame:
    0 = firing TDC of cylinder 1).
    """

    theta0_deg: float
    step_deg: float
    t_s: np.ndarray  # float64 (n,): time the crank passes the grid angle
    omega_rad_s: np.ndarray  # float64 (n,)
    alpha_rad_s2: np.ndarray  # float64 (n,)
    time_s: float

    def __len__(self) -> int:
        return int(self.t_s.shape[0])


@dataclass(frozen=True, eq=False)
class TruthPressure:
    """Simulator ground truth: absolute cylinder pressures on the true-angle grid."""

    theta0_deg: float
    step_deg: float
    pressure_bar: np.ndarray  # float32 (n, n_cylinders)
    time_s: float

    def __len__(self) -> int:
        return int(self.pressure_bar.shape[0])


@dataclass(frozen=True, eq=False)
class _CombustionFigures:
    """The fields :class:`TruthCycle` and :class:`CycleMetrics` share, in their order:
    which cylinder and cycle, its firing TDC, and its pressure figures. Not a block."""

    cycle: int
    cylinder: int
    firing_tdc_deg: float
    pmax_bar: float
    theta_pmax_deg: float  # relative to the firing TDC
    imep_net_bar: float
    imep_gross_bar: float
    pmep_bar: float


@dataclass(frozen=True, eq=False)
class TruthCycle(_CombustionFigures):
    """Simulator ground truth of one combustion event (one cylinder, one cycle)."""

    heat_j: float
    soc_deg: float  # start of combustion, relative to firing TDC
    duration_deg: float
    time_s: float


@dataclass(frozen=True, eq=False)
class TruthEncoder:
    """Simulator ground truth: true angle of each fine-track mark within a revolution."""

    mark_deg: np.ndarray  # float64 (ppr,): true angle of mark k (nominally k deg)
    time_s: float = 0.0


#: The :class:`Marker` kind of a cycle the processing could not evaluate (its ``detail`` says why).
SKIPPED_CYCLE = "skipped_cycle"


@dataclass(frozen=True, eq=False)
class Marker:
    """An event flagged by a source: a glitch, a lost frame, a gap. Never silently fixed."""

    time_s: float
    kind: str
    detail: str = ""
    topic: str = ""
    extra: dict = field(default_factory=dict)


# -- derived blocks: written by processing (crankpress process) under /derived/ -------


@dataclass(frozen=True, eq=False)
class Kinematics:
    """Crank kinematics on the uniform angle grid, calibrated and order-filtered.

    Sample ``i`` is at crank angle ``(first_index + i) * step_deg + frame_offset_deg``
    in the convention frame (``frame_offset_deg`` is 0 or 360 once the firing TDC is
    known). ``segment`` numbers runs of consecutive valid revolutions.
    """

    segment: int
    first_index: int
    step_deg: float
    frame_offset_deg: float
    t_s: np.ndarray  # float64 (n,)
    omega_rad_s: np.ndarray  # float64 (n,), order-filtered
    alpha_rad_s2: np.ndarray  # float64 (n,), order-filtered
    omega_raw_rad_s: np.ndarray  # float64 (n,)
    alpha_raw_rad_s2: np.ndarray  # float64 (n,)
    time_s: float

    def __len__(self) -> int:
        return int(self.t_s.shape[0])


@dataclass(frozen=True, eq=False)
class CylinderPressure:
    """Pegged absolute cylinder pressures of one engine cycle on the angle grid.

    Row ``i`` is at convention-frame crank angle ``theta0_deg + i * step_deg``.
    """

    cycle: int
    theta0_deg: float
    step_deg: float
    pressure_bar: np.ndarray  # float64 (n, n_cylinders)
    time_s: float


@dataclass(frozen=True, eq=False)
class MergedPressure:
    """The merged trace of one engine cycle: around each firing TDC, the firing cylinder."""

    cycle: int
    theta0_deg: float
    step_deg: float
    pressure_bar: np.ndarray  # float64 (n,)
    time_s: float


class CycleFlag(enum.IntFlag):
    """Why figures of a :class:`CycleMetrics` cannot be right (its ``flags``; 0 = none).

    ``PMAX_AT_PEGGING``: no compression seen: Pmax at or below the pegged pressure at intake BDC,
    or the pressure (averaged over +-5 deg) not 0.5 bar above it at the top of the Pmax search window (a
    dead channel: a constant, a toggling last bit, noise or the ADC rail; a wrong TDC, a failed pegging;
    :func:`crankpress.process.flags.cycle_flags`). ``PMAX_AT_EDGE``: the angle of Pmax
    at an end of its search window (the peak lies outside it). ``TDC_UNKNOWN``: the TDC
    offset was neither stated nor estimated, so every figure (each depends on the crank
    angle: the windows, the volumes and the pegging follow from it) is in an arbitrary frame.
    ``SATURATED``: raw samples of the cycle's window at the ADC rail or on a flat top (a
    clipped column): the pressure went beyond the measuring range
    (:mod:`crankpress.process.saturation`; the share is ``CycleMetrics.saturation_fraction``).
    ``PEGGING_DRIFT``: the cycle's pegging offset (knot) departs from the line through its
    neighbours' by more than ``CyclesConfig.peg_drift_bar`` (a step of the sensor's offset, a
    thermal shock that reaches the knot): its absolute pressure, Pmax and heat release may be
    off by that much (``CycleMetrics.peg_departure_bar``).

    Set by ``crankpress predict`` on a reconstruction (``/model/cycles``), beside the measured
    cycle's flags it carries: ``MISFIRE``: the crank kinematics rated the firing a misfire
    (``/derived/misfire``, :mod:`crankpress.process.misfire`): a virtual sensor's Pmax of a firing
    that did not burn is no combustion figure. ``IMPLAUSIBLE_RECONSTRUCTION``: the reconstruction is
    no possible pressure (:func:`crankpress.model.predict.implausible_cycles`; trace and figures NaN).
    """

    PMAX_AT_PEGGING = 1
    PMAX_AT_EDGE = 2
    TDC_UNKNOWN = 4
    SATURATED = 8
    PEGGING_DRIFT = 16
    MISFIRE = 32
    IMPLAUSIBLE_RECONSTRUCTION = 64


class CombustionClass(enum.IntEnum):
    """What a cylinder cycle burnt, from its pressure (:attr:`CycleMetrics.combustion`):
    ``UNKNOWN`` (not classified: a file written before the field existed, a prediction, a
    cycle without heat release), ``NORMAL``, ``PARTIAL_BURN``, ``MISFIRE``. The rule is
    :func:`crankpress.process.metrics.combustion_class` (docs/processing.md "Combustion figures")."""

    UNKNOWN = 0
    NORMAL = 1
    PARTIAL_BURN = 2
    MISFIRE = 3


@dataclass(frozen=True, eq=False)
class CycleMetrics(_CombustionFigures):
    """Combustion metrics of one cylinder in one cycle (processed or predicted)."""

    mfb10_deg: float
    mfb50_deg: float
    mfb90_deg: float
    time_s: float
    source: str = "measured"  # "measured" or a model name
    pmax_sample_bar: float = float("nan")  # the highest sample pmax_bar was refined from (NaN: not recorded)
    flags: int = 0  # CycleFlag: why its figures cannot be right (0 = none known)
    saturation_fraction: float = 0.0  # share of the window's raw samples at the ADC rail or on a flat top
    # a prediction's error bar: 2-sigma half widths (crankpress.model.uncertainty; NaN: measured, or no calibration)
    pmax_band_bar: float = float("nan")
    theta_pmax_band_deg: float = float("nan")
    imep_net_band_bar: float = float("nan")
    # combustion figures (crankpress.process.metrics; NaN / UNKNOWN: not computed, or a file written before them)
    heat_net_j: float = float("nan")  # single-zone net (apparent) heat release, fixed polytropic n
    heat_gross_j: float = float("nan")  # net + Woschni wall heat
    n_compression: float = float("nan")  # polytropic index fitted on compression (log p on log V)
    n_expansion: float = float("nan")  # ... on expansion
    dpdtheta_max_bar_deg: float = float("nan")  # max pressure rise rate (local least-squares slope)
    theta_dpdtheta_max_deg: float = float("nan")  # its angle after firing TDC
    mfb05_deg: float = float("nan")  # start of combustion: 5 % of the net heat released
    burn_0_10_deg: float = float("nan")  # MFB10 - MFB05
    burn_10_90_deg: float = float("nan")  # MFB90 - MFB10
    combustion: int = 0  # CombustionClass
    # knock (crankpress.process.knock; NaN: no knock band on these samples, or an older file)
    knock_mapo_bar: float = float("nan")  # largest |band-passed pressure| over 0..70 deg after firing TDC
    knock_integral_bar_deg: float = float("nan")  # integral of |band-passed pressure| over that window
    knock_onset_deg: float = float("nan")  # first crossing of the knock threshold (NaN: no knock)
    knock_frequency_hz: float = float("nan")  # the knock frequency the band was set from (Draper)
    knock_noise_bar: float = float("nan")  # RMS of the band-passed pressure over -50..-20 deg
    # pegging (crankpress.process.pegging): the offset added at this cycle's knot, and its departure from the
    # line through the neighbouring cycles' knots (the drift check), bar (NaN: not recorded)
    peg_offset_bar: float = float("nan")
    peg_departure_bar: float = float("nan")



class MisfireClass(enum.IntEnum):
    """What the crank kinematics say about one firing (:class:`MisfireCheck` ``misfire``)."""

    FIRED = 0
    MISFIRE = 1
    UNRATED = 2  # no full past to compare with (the first engine cycles of a kinematics segment)


@dataclass(frozen=True, eq=False)
class MisfireCheck:
    """Misfire check of one firing from the crank kinematics alone (:mod:`crankpress.process.misfire`).

    ``roughness`` is the RMS of the firing's normalised speed innovations (about 1 when fired);
    above ``threshold`` the firing is rated ``MisfireClass.MISFIRE``.
    """

    cycle: int
    cylinder: int
    firing_tdc_deg: float
    roughness: float
    threshold: float
    misfire: int  # MisfireClass
    time_s: float

#: All block types, for registries and round-trip tests.
BLOCK_TYPES: tuple[type, ...] = (
    CounterBlock,
    AnalogBlock,
    Setpoint,
    TruthKinematics,
    TruthPressure,
    TruthCycle,
    TruthEncoder,
    Marker,
    Kinematics,
    CylinderPressure,
    MergedPressure,
    CycleMetrics,
    MisfireCheck,
)


# -- blocks appended with the acquisition adapters (CAN, TDMS, sampled signals) -------


@dataclass(frozen=True, eq=False)
class ToothBlock:
    """Consecutive crank-wheel tooth edges, timestamped by a free-running timer.

    The tooth-wheel counterpart of :class:`CounterBlock`, as a production ECU or a
    capture board delivers it (e.g. over CAN, docs/can-frame-layout.md).

    Attributes
    ----------
    channel : str
        Wheel name, e.g. ``"crank"``.
    timer_hz : float
        Frequency of the timer that latched the edges, Hz.
    bits : int
        Timer width; values wrap modulo ``2**bits``.
    first_tooth : int
        Sequence number of the first tooth in this block (0 = first tooth recorded);
        consecutive blocks continue without gaps unless teeth were lost.
    ticks : ndarray of uint32, shape (n,)
        Latched timer values.
    gap : ndarray of uint8, shape (n,)
        1 where the tooth is the first one after the missing-tooth gap, else 0.
    teeth : int
        Tooth positions of the wheel including the missing ones (60 for a 60-2 wheel).
    missing : int
        Missing teeth forming the gap (2 for a 60-2 wheel).
    time_s : float
        Time of the first tooth, s: on the ADC's time axis (sample 0 at 0 s) when the teeth
        were sampled beside an ADC (an imported pickup signal; the tooth path places the
        pressure by it), else since the recording's first tooth (a CAN log).
    pattern : str
        The wheel as :attr:`crankpress.wheel.Wheel.name` (a pattern string such as ``"36-2-1"``
        or an ``x``/``.`` map); ``""`` (and every file written before the field existed): the
        ``teeth - missing`` wheel with one gap. With a pattern, ``teeth`` is the wheel's pitch
        positions and ``missing`` the positions without a tooth, and ``gap`` flags every tooth
        after a gap (:attr:`crankpress.wheel.SyncTables.event`).
    """

    channel: str
    timer_hz: float
    bits: int
    first_tooth: int
    ticks: np.ndarray
    gap: np.ndarray
    teeth: int
    missing: int
    time_s: float
    pattern: str = ""

    @property
    def wheel(self) -> Wheel:
        """The wheel (:class:`crankpress.wheel.Wheel`) from :attr:`pattern`, else ``teeth - missing``."""
        return Wheel.from_pattern(self.pattern) if self.pattern else Wheel.missing_tooth(self.teeth, self.missing)

    def __len__(self) -> int:
        return int(self.ticks.shape[0])


@dataclass(frozen=True, eq=False)
class CanFrameBlock:
    """Raw CAN / CAN FD frames exactly as received, in arrival order.

    Attributes
    ----------
    channel : str
        Bus name (the python-can channel, or the log file's channel).
    timestamp_s : ndarray of float64, shape (n,)
        Receive time of each frame on the receiver's clock, s since the first frame
        of the recording's stream.
    arbitration_id : ndarray of uint32, shape (n,)
        CAN identifiers (11 or 29 bit).
    dlc : ndarray of uint8, shape (n,)
        Data length of each frame in bytes (0..8 classic, up to 64 for CAN FD).
    data : ndarray of uint8, shape (sum(dlc),)
        The payloads, concatenated; frame ``i`` is ``data[off[i]:off[i] + dlc[i]]``
        with ``off = cumsum(dlc) - dlc``.
    is_fd : ndarray of uint8, shape (n,)
        1 for a CAN FD frame.
    is_extended : ndarray of uint8, shape (n,)
        1 for a 29-bit identifier.
    time_s : float
        ``timestamp_s[0]``.
    """

    channel: str
    timestamp_s: np.ndarray
    arbitration_id: np.ndarray
    dlc: np.ndarray
    data: np.ndarray
    is_fd: np.ndarray
    is_extended: np.ndarray
    time_s: float

    def __len__(self) -> int:
        return int(self.arbitration_id.shape[0])

    def payloads(self) -> list:
        """Payload of each frame, as bytes."""
        off = np.concatenate([[0], np.cumsum(self.dlc.astype(np.int64))])
        raw = self.data.tobytes()
        return [raw[off[i]:off[i + 1]] for i in range(len(self))]


BLOCK_TYPES = BLOCK_TYPES + (ToothBlock, CanFrameBlock)

#: Any block of :data:`BLOCK_TYPES`, for annotations.
Block = (
    CounterBlock | AnalogBlock | Setpoint | TruthKinematics | TruthPressure | TruthCycle | TruthEncoder | Marker
    | Kinematics | CylinderPressure | MergedPressure | CycleMetrics | ToothBlock | CanFrameBlock
)
