"""Every parameter of the simulated test bed, as frozen dataclasses with defaults.

``SimConfig.from_toml(path)`` reads a file of nested sections (``[combustion]``,
``[dyno]`` ...); keys that are left out keep their defaults, unknown keys are an error
that names the key. ``SimConfig().to_toml()`` writes all defaults, for a user to edit.
See docs/simulator.md for the meaning of each parameter.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from crankpress.documents import read_toml
from crankpress.engine import EngineGeometry
from crankpress.plausibility import GEOMETRY_RANGES

__all__ = ["SimConfig", "SimConfigError"]


class SimConfigError(ValueError):
    """A simulator configuration is invalid; the message names the offending key."""


@dataclass(frozen=True)
class EngineConfig:
    """Engine geometry (slider-crank) and crankcase pressure."""

    bore_m: float = 0.079
    stroke_m: float = 0.0765
    conrod_m: float = 0.135
    compression_ratio: float = 10.0
    n_cylinders: int = 3
    firing_tdc_deg: tuple = (0.0, 240.0, 480.0)
    crankcase_pressure_bar: float = 1.0

    def geometry(self) -> EngineGeometry:
        return EngineGeometry(self.bore_m, self.stroke_m, self.conrod_m,
                              self.compression_ratio, self.n_cylinders,
                              tuple(float(v) for v in self.firing_tdc_deg))


@dataclass(frozen=True)
class CombustionConfig:
    """Wiebe heat release, its cycle-to-cycle variation and the fuel energy chain."""

    soc_mean_deg: float = -20.0
    soc_sigma_deg: float = 1.8
    duration_mean_deg: float = 55.0
    duration_sigma_deg: float = 3.5
    #: Correlation of burn duration with start of combustion (late start -> longer burn).
    duration_soc_correlation: float = 0.3
    energy_sigma_rel: float = 0.015
    wiebe_a: float = 5.0
    wiebe_m: float = 2.0
    polytropic_n: float = 1.30
    #: Apparent (net) heat release as a fraction of the fuel energy.
    heat_release_efficiency: float = 0.50
    lhv_j_per_kg: float = 43.0e6
    air_fuel_ratio: float = 14.7
    #: Step of the fine local-angle pressure table, deg.
    table_step_deg: float = 0.1
    #: Fuel cut: no combustion, the dynamometer drives the engine at the set speed
    #: (losses of the closed phase from [motored]; the brake torque comes out negative).
    motored: bool = False
    #: Chance that a cylinder-cycle misfires (no heat release), drawn per cylinder-cycle.
    misfire_probability: float = 0.0
    #: Cylinder 1 misfires in every cycle k with k mod misfire_every = 0 (0 = never).
    misfire_every: int = 0
    #: Chance that a cylinder-cycle that does not misfire burns only partly.
    partial_burn_probability: float = 0.0
    #: Fraction of the cycle's heat a partial burn releases.
    partial_burn_fraction: float = 0.5
    #: Chance that a cylinder-cycle that burns fully knocks, drawn per cylinder-cycle.
    knock_probability: float = 0.0
    #: Median MAPO of a knocking cycle: the largest amplitude of its pressure oscillation, bar.
    knock_amplitude_bar: float = 2.0
    #: Log-normal spread of that amplitude (standard deviation of its natural log).
    knock_amplitude_sigma: float = 0.5
    #: The oscillation starts where the cycle's Wiebe mass fraction burned reaches this.
    knock_onset_mfb: float = 0.6
    #: Time constant of the oscillation's decay, s.
    knock_decay_s: float = 0.8e-3
    #: Time constant of its build-up after the onset, s.
    knock_rise_s: float = 0.1e-3


@dataclass(frozen=True)
class GasExchangeConfig:
    """Valve events, exhaust back pressure and the air charge."""

    ivc_deg: float = -140.0
    evo_deg: float = 140.0
    blowdown_deg: float = 40.0
    exhaust_pressure_bar: float = 1.05
    #: Width of the exhaust -> manifold blend centred on gas-exchange TDC, deg.
    overlap_blend_deg: float = 25.0
    manifold_temperature_k: float = 300.0
    volumetric_efficiency: float = 0.85
    gas_constant_j_per_kg_k: float = 287.0
    manifold_min_bar: float = 0.2
    manifold_max_bar: float = 1.0


@dataclass(frozen=True)
class MotoredConfig:
    """Closed-phase losses of a motored (fuel-cut) cycle: wall heat transfer and blow-by."""

    #: Manifold pressure while motored (throttle wide open), bar.
    manifold_bar: float = 1.0
    #: Charge temperature at IVC (manifold air heated by the ports), K.
    ivc_temperature_k: float = 325.0
    #: Mean temperature of head, piston crown and liner, K.
    wall_temperature_k: float = 420.0
    #: Woschni's C1 for compression and expansion (gas velocity = C1 x mean piston speed).
    woschni_c1: float = 2.28
    #: Factor on Woschni's heat transfer coefficient (motored small engines lose more heat
    #: than his correlation says; Hohenberg's gives about 1.5x).
    heat_transfer_scale: float = 1.5
    #: Effective leak area past the rings, per cylinder, mm^2 (0 = no blow-by).
    blowby_area_mm2: float = 0.5
    blowby_discharge_coefficient: float = 0.7


@dataclass(frozen=True)
class CrankTrainConfig:
    """Crank + flywheel inertia, reciprocating mass, friction (FMEP) and the ODE step."""

    j0_kg_m2: float = 0.12
    reciprocating_mass_kg: float = 0.4
    #: FMEP_bar = c0 + c1 (N/1000) + c2 (N/1000)^2, N in rpm.
    fmep_c0_bar: float = 0.97
    fmep_c1_bar: float = 0.15
    fmep_c2_bar: float = 0.05
    #: RK4 step. 20 us changes edge times by < 0.1 ns against 10 us (well below the
    #: 12.5 ns counter tick) at 1.5x the speed.
    step_s: float = 20.0e-6


@dataclass(frozen=True)
class CouplingConfig:
    """Torsional spring-damper between flywheel and dynamometer (linear, or a dual-mass flywheel)."""

    #: First torsional mode the stiffness is chosen for, Hz (ignored if stiffness set).
    mode_hz: float = 16.5
    damping_ratio: float = 0.07
    #: Explicit stiffness, N m/rad; 0 = derive from mode_hz.
    stiffness_nm_per_rad: float = 0.0
    #: Explicit damping, N m s/rad; 0 = derive from damping_ratio.
    damping_nm_s_per_rad: float = 0.0
    #: Total free play of the coupling, deg: no spring torque inside +-lash/2 (0 = none).
    lash_deg: float = 0.0
    #: Twist beyond the free play at which the soft first stage (the stiffness above) ends and
    #: the stiff stop begins, deg (0 = one linear stage).
    stop_twist_deg: float = 0.0
    #: Stiffness of the stop over that of the first stage.
    stop_stiffness_ratio: float = 10.0
    #: Friction torque of the arc springs against the twist rate, N m (a smooth sign; 0 = none).
    hysteresis_nm: float = 0.0
    #: Torque a clutch in series with the coupling transmits before it slips, N m (0 = never slips).
    clutch_capacity_nm: float = 0.0


@dataclass(frozen=True)
class DamperConfig:
    """Torsional damper on the crank nose: a ring coupled to the crank by a spring-damper."""

    #: Inertia of the ring, kg m^2 (0 = no damper).
    inertia_kg_m2: float = 0.0
    #: Natural frequency of the ring against a crank held still, Hz: sqrt(k_r / J_r) / 2 pi.
    mode_hz: float = 300.0
    #: Damping ratio of the ring's spring-damper (rubber: about 0.1).
    damping_ratio: float = 0.1


@dataclass(frozen=True)
class DynoConfig:
    """DC dynamometer under PI speed control."""

    j_kg_m2: float = 0.35
    #: Speed-loop crossover, Hz (Kp = 2 pi f J_total).
    bandwidth_hz: float = 1.5
    #: Integral corner, Hz (Ki = 2 pi f Kp).
    integral_hz: float = 0.3
    torque_lag_s: float = 0.005
    #: Unrecorded warm-up before the trigger, s.
    preroll_s: float = 3.0


@dataclass(frozen=True)
class EncoderConfig:
    """Optical encoder: exact 1 ppr index, 360 ppr track with a fixed mark error pattern."""

    ppr: int = 360
    #: Seed of the mark error pattern (the same encoder in every recording).
    seed: int = 475
    error_rms_deg: float = 0.03
    #: Share of the error variance in low harmonics (rest is mark-to-mark random).
    harmonic_fraction: float = 0.6
    n_harmonics: int = 4
    #: Where the engine's 1 ppr index edge lies, crank deg after the firing TDC of
    #: cylinder 1 (the encoder's mounting; the marks keep their place relative to the
    #: index). Real engines: a fraction of a degree up to any angle. Ignored on the
    #: coast-down rig.
    index_angle_deg: float = 0.0
    #: The index edge coincides with mark 0 (a Z pulse aligned to A): e_0 = 0 instead of
    #: mark 0 lying just after the index.
    index_on_mark: bool = False
    #: Once-per-revolution mark error of a disc mounted off-centre, deg amplitude: mark k moves by
    #: ``eccentricity_deg sin(2 pi k / ppr)`` (on top of the pattern above; 0 = centred).
    eccentricity_deg: float = 0.0


@dataclass(frozen=True)
class CounterConfig:
    """Free-running counters latched at each rising edge."""

    timebase_hz: float = 80.0e6
    bits: int = 32
    #: Counter value at the trigger; -1 = draw from the run seed.
    start_ticks: int = -1
    #: Edge-timing jitter of both counter trains, ns RMS (Gaussian, from the run seed).
    jitter_ns: float = 0.0


@dataclass(frozen=True)
class PressureSensorConfig:
    """Piezo transducer + charge amplifier (one per cylinder)."""

    bar_per_volt: float = 15.0
    #: True gain differs from the calibration by at most this fraction (uniform).
    gain_error_max_rel: float = 0.0005
    #: Standard deviation of the per-sensor linear drift rate, bar/s.
    drift_sigma_bar_per_s: float = 0.03
    noise_bar: float = 0.02
    clip_v: float = 10.0
    #: Thermal shock: the most negative offset after a cycle of nominal heat release, bar
    #: (proportional to the cycle's heat; 0 = none).
    thermal_shock_bar: float = 0.0
    #: Time from the start of combustion to the thermal shock's deepest point, s (it recovers
    #: as ``x exp(1 - x)``, ``x`` = time / this).
    thermal_shock_time_s: float = 0.005
    #: A step of every sensor's offset (a charge-amplifier or cable disturbance), bar (0 = none) ...
    offset_step_bar: float = 0.0
    #: ... at this time after the trigger, s.
    offset_step_time_s: float = 1.0


@dataclass(frozen=True)
class ManifoldSensorConfig:
    """Absolute manifold pressure sensor (0-2.5 bar over 0-10 V)."""

    bar_per_volt: float = 0.25
    offset_bar: float = 0.0
    noise_bar: float = 0.003
    #: Pulsation amplitude at firing frequency, bar.
    pulsation_bar: float = 0.01


@dataclass(frozen=True)
class AdcConfig:
    """Simultaneous-sampling ADC on its own time base, started by the trigger."""

    channels: tuple = ("p_cyl1", "p_cyl2", "p_cyl3", "p_man")
    sample_rate_hz: float = 100.0e3
    bits: int = 14
    range_v: float = 10.0
    clock_error_ppm: float = 0.0


@dataclass(frozen=True)
class CoastDownConfig:
    """Encoder calibration rig: disc coasting to rest under bearing friction."""

    disc_inertia_kg_m2: float = 475.0e-6
    initial_speed_rpm: float = 600.0
    coulomb_nm: float = 0.0082
    viscous_nm_s_per_rad: float = 3.0e-5
    aero_nm_s2_per_rad2: float = 2.0e-7
    step_s: float = 10.0e-6


@dataclass(frozen=True)
class SimConfig:
    """All parameters of the simulated test bed, one frozen section per subsystem."""

    engine: EngineConfig = field(default_factory=EngineConfig)
    combustion: CombustionConfig = field(default_factory=CombustionConfig)
    gas_exchange: GasExchangeConfig = field(default_factory=GasExchangeConfig)
    motored: MotoredConfig = field(default_factory=MotoredConfig)
    crank_train: CrankTrainConfig = field(default_factory=CrankTrainConfig)
    coupling: CouplingConfig = field(default_factory=CouplingConfig)
    damper: DamperConfig = field(default_factory=DamperConfig)
    dyno: DynoConfig = field(default_factory=DynoConfig)
    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    counters: CounterConfig = field(default_factory=CounterConfig)
    pressure_sensor: PressureSensorConfig = field(default_factory=PressureSensorConfig)
    manifold_sensor: ManifoldSensorConfig = field(default_factory=ManifoldSensorConfig)
    adc: AdcConfig = field(default_factory=AdcConfig)
    coast_down: CoastDownConfig = field(default_factory=CoastDownConfig)

    def __post_init__(self):
        for sec_name in _SECTIONS:  # every number finite and within its plausible range (_BOUNDS)
            sec = getattr(self, sec_name)
            for f in dataclasses.fields(sec):
                _check_value(sec_name, f.name, getattr(sec, f.name))
        n = self.engine.n_cylinders
        tdcs = self.engine.firing_tdc_deg
        if len(tdcs) != n or not all(isinstance(v, (int, float)) and 0.0 <= v < 720.0 for v in tdcs):
            raise SimConfigError(f"engine.firing_tdc_deg = {list(tdcs)}: need n_cylinders = {n} angles "
                                 "in [0, 720) deg; give one per cylinder")
        try:
            self.engine.geometry()
        except ValueError as exc:  # the slider-crank's own checks (con-rod longer than the crank radius ...)
            raise SimConfigError(f"[engine]: {exc}") from exc
        allowed = {f"p_cyl{i + 1}" for i in range(n)} | {"p_man", "p_exh"}
        for name in self.adc.channels:
            if name not in allowed:
                raise SimConfigError(
                    f"adc.channels: unknown channel {name!r}; allowed: {sorted(allowed)}")
        if len(self.adc.channels) > 8:
            raise SimConfigError("adc.channels: the ADC has at most 8 channels")
        if self.counters.start_ticks >= 2**self.counters.bits:
            raise SimConfigError("counters.start_ticks must be < 2**bits (or -1)")
        if self.gas_exchange.manifold_min_bar > self.gas_exchange.manifold_max_bar:
            raise SimConfigError("gas_exchange.manifold_min_bar must not exceed manifold_max_bar")
        cp = self.coupling
        if cp.clutch_capacity_nm > 0.0 and cp.damping_ratio == 0.0 and cp.damping_nm_s_per_rad == 0.0:
            raise SimConfigError("coupling.clutch_capacity_nm needs a damped coupling (its slip relieves the "
                                 "damper); set coupling.damping_ratio > 0")
        if 2 * self.encoder.n_harmonics >= self.encoder.ppr:
            raise SimConfigError("encoder.n_harmonics must be below ppr / 2 (the pattern has ppr marks)")

    def unrecorded_cylinders(self) -> list[int]:
        """The cylinders (1-based) whose pressure ``adc.channels`` does not record (no ``p_cylN``)."""
        return [c for c in range(1, self.engine.n_cylinders + 1) if f"p_cyl{c}" not in self.adc.channels]

    # ---- derived coupling values ---------------------------------------------------
    def coupling_stiffness_nm_per_rad(self) -> float:
        """Coupling stiffness, N m/rad: explicit, or chosen for ``coupling.mode_hz``.

        Uses the mean engine-side inertia (J0 plus the cycle-mean reciprocating
        inertia) and the dyno inertia in the two-inertia formula.
        """
        if self.coupling.stiffness_nm_per_rad > 0.0:
            return self.coupling.stiffness_nm_per_rad
        je, jd = self.mean_engine_inertia_kg_m2(), self.dyno.j_kg_m2
        w = 2.0 * math.pi * self.coupling.mode_hz
        return w * w / (1.0 / je + 1.0 / jd)

    def coupling_damping_nm_s_per_rad(self) -> float:
        """Coupling damping, N m s/rad: explicit, or from ``coupling.damping_ratio``."""
        if self.coupling.damping_nm_s_per_rad > 0.0:
            return self.coupling.damping_nm_s_per_rad
        je, jd = self.mean_engine_inertia_kg_m2(), self.dyno.j_kg_m2
        mu = je * jd / (je + jd)
        k = self.coupling_stiffness_nm_per_rad()
        return 2.0 * self.coupling.damping_ratio * math.sqrt(k * mu)

    def damper_stiffness_nm_per_rad(self) -> float:
        """Stiffness of the damper ring's spring, N m/rad: ``(2 pi mode_hz)^2 J_r``."""
        w = 2.0 * math.pi * self.damper.mode_hz
        return w * w * self.damper.inertia_kg_m2

    def damper_damping_nm_s_per_rad(self) -> float:
        """Damping of the damper ring, N m s/rad: ``2 zeta sqrt(k_r J_r)``."""
        return 2.0 * self.damper.damping_ratio * math.sqrt(self.damper_stiffness_nm_per_rad()
                                                           * self.damper.inertia_kg_m2)

    def mean_engine_inertia_kg_m2(self) -> float:
        """J0 plus the revolution-mean reciprocating inertia, kg m^2."""
        import numpy as np

        g = self.engine.geometry()
        th = np.arange(0.0, 360.0, 0.5)
        rec = g.reciprocating_inertia_kg_m2(th, self.crank_train.reciprocating_mass_kg)
        return self.crank_train.j0_kg_m2 + float(rec.mean())

    # ---- (de)serialisation ---------------------------------------------------------
    def to_dict(self) -> dict:
        """Nested JSON-able dict (tuples become lists)."""
        out = {}
        for name in _SECTIONS:
            sec = dataclasses.asdict(getattr(self, name))
            out[name] = {k: (list(v) if isinstance(v, tuple) else v) for k, v in sec.items()}
        return out

    @classmethod
    def from_dict(cls, data: dict, *, origin: str = "config") -> SimConfig:
        """Build from a nested dict; missing keys keep defaults, unknown keys raise."""
        sections = {}
        for sec_name, values in data.items():
            if sec_name not in _SECTIONS:
                raise SimConfigError(
                    f"{origin}: unknown section [{sec_name}]; known: {', '.join(_SECTIONS)}")
            if not isinstance(values, dict):
                raise SimConfigError(f"{origin}: [{sec_name}] must be a table")
            sec_cls = _SECTIONS[sec_name]
            fields = {f.name: f for f in dataclasses.fields(sec_cls)}
            kwargs = {}
            for key, value in values.items():
                if key not in fields:
                    raise SimConfigError(
                        f"{origin}: unknown key '{sec_name}.{key}'; use one of the keys of "
                        f"[{sec_name}]: {', '.join(fields)}")
                kwargs[key] = _coerce(sec_name, key, value, fields[key].default)
            sections[sec_name] = sec_cls(**kwargs)
        try:
            return cls(**sections)
        except SimConfigError as exc:
            raise SimConfigError(f"{origin}: {exc}") from None

    @classmethod
    def from_toml(cls, path: str | Path) -> SimConfig:
        """Read a TOML file of nested sections (see :meth:`to_toml`)."""
        data = read_toml(path)
        return cls.from_dict(data, origin=str(path))

    def to_toml(self) -> str:
        """All parameters as TOML text (readable back by :meth:`from_toml`)."""
        lines = ["# crankpress simulated test bed configuration (see docs/simulator.md)"]
        for sec_name, values in self.to_dict().items():
            lines.append("")
            lines.append(f"[{sec_name}]")
            for key, value in values.items():
                lines.append(f"{key} = {_toml_value(value)}")
        return "\n".join(lines) + "\n"

    def replace(self, **sections: Any) -> SimConfig:
        """Copy with whole sections or ``section={key: value}`` dicts replaced."""
        new = {}
        for name, value in sections.items():
            if isinstance(value, dict):
                value = dataclasses.replace(getattr(self, name), **value)
            new[name] = value
        return dataclasses.replace(self, **new)


#: Section name -> its dataclass, in the order of the fields of :class:`SimConfig` (the one
#: list of sections; TOML files are written and checked in this order).
_SECTIONS: dict[str, Any] = {f.name: f.default_factory for f in dataclasses.fields(SimConfig)}  # name -> class

#: ``"section.key": (low, high, why)``: the plausible range of every number of the simulator's
#: configuration, both ends included, with the argument for it. Values outside are refused
#: on load (:class:`SimConfigError` naming the key), before a simulation that would produce
#: nonsense or spin for minutes on it (a 79 m bore stalls the crank train in its pre-roll).
#: Non-finite values are refused everywhere. Every numeric field has an entry (tested).
_BORE_MM, _STROKE_MM = GEOMETRY_RANGES["bore_mm"], GEOMETRY_RANGES["stroke_mm"]
_BOUNDS: dict[str, tuple[float, float, str]] = {
    "engine.bore_m": (_BORE_MM[0] / 1e3, _BORE_MM[1] / 1e3, "the bores of an engine description (GEOMETRY_RANGES)"),
    "engine.stroke_m": (_STROKE_MM[0] / 1e3, _STROKE_MM[1] / 1e3, "the strokes of an engine description"),
    "engine.conrod_m": (0.03, 1.5, "con-rods are 1.5-2.5 strokes long"),
    "engine.compression_ratio": (*GEOMETRY_RANGES["compression_ratio"], "as an engine description"),
    "engine.n_cylinders": (1, 16, "1 to 16 cylinders on one crank"),
    "engine.crankcase_pressure_bar": (0.5, 2.0, "the crankcase breathes to the atmosphere, +-1 bar"),
    "combustion.soc_mean_deg": (-60.0, 30.0, "start of combustion: 60 deg before to 30 deg after firing TDC"),
    "combustion.soc_sigma_deg": (0.0, 10.0, "cycle-to-cycle scatter of a running engine: a few deg"),
    "combustion.duration_mean_deg": (5.0, 150.0, "burn durations: 5 (knock-like) to 150 deg (very lean)"),
    "combustion.duration_sigma_deg": (0.0, 30.0, "scatter well below the duration itself"),
    "combustion.duration_soc_correlation": (-1.0, 1.0, "a correlation coefficient"),
    "combustion.energy_sigma_rel": (0.0, 0.5, "cycle energy scatter: 1-10 %, 50 % near misfire"),
    "combustion.wiebe_a": (1.0, 10.0, "Wiebe efficiency parameter: 6.9 = 99.9 % burnt"),
    "combustion.wiebe_m": (0.1, 5.0, "Wiebe shape: 0.5-3 in the literature"),
    "combustion.polytropic_n": (1.0, 1.45, "between isothermal (1) and adiabatic air (1.4)"),
    "combustion.heat_release_efficiency": (0.0, 1.0, "a fraction of the fuel energy (0: no combustion, an overrun)"),
    "combustion.lhv_j_per_kg": (1.0e7, 1.5e8, "lower heating values: 20 MJ/kg (methanol) to 120 (hydrogen)"),
    "combustion.air_fuel_ratio": (2.0, 100.0, "stoichiometric methanol 6.4 to lean diesel ~70"),
    "combustion.table_step_deg": (0.01, 1.0, "finer costs memory for nothing, coarser smears the pressure rise"),
    "combustion.misfire_probability": (0.0, 0.5, "misfire rates: 0 to a few %; above half the engine does not run"),
    "combustion.misfire_every": (0, 10000, "a periodic misfire of cylinder 1: every cycle (1) to rarely"),
    "combustion.partial_burn_probability": (0.0, 1.0, "a probability"),
    "combustion.partial_burn_fraction": (0.0, 1.0, "a fraction of the cycle's heat"),
    "combustion.knock_probability": (0.0, 1.0, "a probability"),
    "combustion.knock_amplitude_bar": (0.0, 50.0, "MAPO: below 1 bar light knock, several bar heavy, tens destructive"),
    "combustion.knock_amplitude_sigma": (0.0, 2.0, "cycle-to-cycle knock intensity scatters by a factor of a few"),
    "combustion.knock_onset_mfb": (0.05, 0.99, "the end gas autoignites late in the burn"),
    "combustion.knock_decay_s": (1.0e-5, 1.0e-2, "the chamber's oscillation dies out within a few ms"),
    "combustion.knock_rise_s": (0.0, 1.0e-3, "from a step (0) to a build-up over a few periods"),
    "gas_exchange.ivc_deg": (-240.0, -60.0, "inlet closes 60 before to 120 deg after BDC (-180)"),
    "gas_exchange.evo_deg": (60.0, 240.0, "exhaust opens 120 before to 60 deg after BDC (180)"),
    "gas_exchange.blowdown_deg": (1.0, 120.0, "blow-down lasts a part of the exhaust stroke"),
    "gas_exchange.exhaust_pressure_bar": (0.8, 5.0, "atmospheric to a turbocharger's back pressure"),
    "gas_exchange.overlap_blend_deg": (1.0, 120.0, "valve overlap: a few to ~100 deg"),
    "gas_exchange.manifold_temperature_k": (230.0, 400.0, "intake air from -43 to 127 C"),
    "gas_exchange.volumetric_efficiency": (0.1, 1.5, "throttled to turbocharged"),
    "gas_exchange.gas_constant_j_per_kg_k": (250.0, 320.0, "air 287; fuel-air mixtures and burnt gas nearby"),
    "gas_exchange.manifold_min_bar": (0.1, 3.0, "closed throttle ~0.2 bar to boosted"),
    "gas_exchange.manifold_max_bar": (0.2, 5.0, "wide open ~1 bar to boosted"),
    "motored.manifold_bar": (0.2, 3.0, "closed throttle to boosted"),
    "motored.ivc_temperature_k": (200.0, 600.0, "charge at IVC: cold air to hot residuals"),
    "motored.wall_temperature_k": (250.0, 700.0, "cold start to hot piston crown"),
    "motored.woschni_c1": (0.5, 10.0, "Woschni: 2.28 (compression), 6.18 (gas exchange)"),
    "motored.heat_transfer_scale": (0.0, 10.0, "a factor on Woschni's coefficient (0 = adiabatic)"),
    "motored.blowby_area_mm2": (0.0, 50.0, "ring leakage: 0 (tight) to a broken ring"),
    "motored.blowby_discharge_coefficient": (0.01, 1.0, "a discharge coefficient"),
    "crank_train.j0_kg_m2": (1.0e-3, 100.0, "crank and flywheel: 0.01 (small single) to ~20 (large diesels)"),
    "crank_train.reciprocating_mass_kg": (0.0, 100.0, "piston, pin and part of the rod, per cylinder"),
    "crank_train.fmep_c0_bar": (0.0, 5.0, "friction mean effective pressure: ~1 bar at idle"),
    "crank_train.fmep_c1_bar": (-5.0, 5.0, "a fit coefficient of FMEP over speed"),
    "crank_train.fmep_c2_bar": (-5.0, 5.0, "a fit coefficient of FMEP over speed squared"),
    "crank_train.step_s": (1.0e-6, 1.0e-4, "RK4 step: 100 us is ~5 deg at 8000 rpm; 1 us costs 20x the default"),
    "coupling.mode_hz": (0.5, 500.0, "first torsional modes of test-bed drivelines: a few Hz to a few 100"),
    "coupling.damping_ratio": (0.0, 1.0, "a damping ratio, up to critical"),
    "coupling.stiffness_nm_per_rad": (0.0, 1.0e8, "0 = from mode_hz; else a shaft's stiffness"),
    "coupling.damping_nm_s_per_rad": (0.0, 1.0e5, "0 = from damping_ratio; else a coupling's damping"),
    "coupling.lash_deg": (0.0, 10.0, "free play of couplings and dual-mass flywheels: 0 to a few deg"),
    "coupling.stop_twist_deg": (0.0, 90.0, "first stage of dual-mass-flywheel arc springs: up to ~60 deg"),
    "coupling.stop_stiffness_ratio": (1.0, 100.0, "a stop stiffer than the first stage: 5-20 for arc springs"),
    "coupling.hysteresis_nm": (0.0, 500.0, "arc-spring friction: a few to tens of N m in car DMFs"),
    "coupling.clutch_capacity_nm": (0.0, 1.0e5, "0 = never slips; car clutches hold ~1.2-1.5x the engine's torque"),
    "damper.inertia_kg_m2": (0.0, 10.0, "crank-nose damper rings: 0 (none) to ~0.02 (cars), ~1 (large diesels)"),
    "damper.mode_hz": (1.0, 2000.0, "tuned to a crank mode or an order: tens to hundreds of Hz"),
    "damper.damping_ratio": (0.0, 1.0, "a damping ratio; rubber dampers about 0.05-0.15"),
    "dyno.j_kg_m2": (1.0e-3, 100.0, "dynamometer rotors: as the crank train"),
    "dyno.bandwidth_hz": (0.01, 50.0, "speed loops of test beds: below the torsional mode"),
    "dyno.integral_hz": (0.0, 50.0, "integral corner: 0 (P only) up to the bandwidth's range"),
    "dyno.torque_lag_s": (1.0e-4, 1.0, "current loop of the drive: ms; 0 would divide the lag by zero"),
    "dyno.preroll_s": (0.0, 60.0, "warm-up before the trigger: seconds (each costs simulation time)"),
    "encoder.ppr": (36, 7200, "crank encoders: 360-3600 marks; 36 is 10 deg"),
    "encoder.seed": (0, 2**32 - 1, "a seed of numpy's generator"),
    "encoder.error_rms_deg": (0.0, 0.1, "mark errors of optical encoders: hundredths of a degree"),
    "encoder.harmonic_fraction": (0.0, 1.0, "a fraction of the variance"),
    "encoder.n_harmonics": (0, 50, "eccentricity and its overtones: a few"),
    "encoder.index_angle_deg": (-359.999, 359.999, "an angle within one revolution"),
    "encoder.eccentricity_deg": (0.0, 0.5, "off-centre by e at radius r: e/r rad (0.01 mm at 20 mm = 0.03 deg)"),
    "counters.timebase_hz": (1.0e6, 1.0e9, "counter clocks of DAQ cards: 1 MHz to 1 GHz"),
    "counters.bits": (16, 48, "counter widths: 16 to 48 bits (kept in 64-bit integers)"),
    "counters.start_ticks": (-1, 2**48 - 1, "-1 (from the seed) or a value of the counter"),
    "counters.jitter_ns": (0.0, 1.0e5, "edge jitter up to 100 us"),
    "pressure_sensor.bar_per_volt": (0.1, 100.0, "piezo with charge amplifier: 1-50 bar/V on a +-10 V input"),
    "pressure_sensor.gain_error_max_rel": (0.0, 0.1, "a calibrated gain is within a few per mille"),
    "pressure_sensor.drift_sigma_bar_per_s": (0.0, 10.0, "thermal drift: hundredths of a bar per second"),
    "pressure_sensor.noise_bar": (0.0, 5.0, "noise of a running engine's transducer: ~0.01-0.1 bar"),
    "pressure_sensor.clip_v": (0.5, 20.0, "the amplifier's output rail: +-10 V"),
    "pressure_sensor.thermal_shock_bar": (0.0, 3.0, "piezo thermal shock: tens of mbar (cooled) to ~1 bar"),
    "pressure_sensor.thermal_shock_time_s": (1.0e-4, 0.1, "the diaphragm heats within the expansion stroke: ms"),
    "pressure_sensor.offset_step_bar": (-5.0, 5.0, "an offset jump of a charge amplifier: a fraction of a bar"),
    "pressure_sensor.offset_step_time_s": (0.0, 1.0e5, "any time within the recording"),
    "manifold_sensor.bar_per_volt": (0.01, 10.0, "0-2.5 bar over 0-10 V is 0.25 bar/V"),
    "manifold_sensor.offset_bar": (-2.0, 2.0, "an offset within the sensor's range"),
    "manifold_sensor.noise_bar": (0.0, 0.5, "a few mbar"),
    "manifold_sensor.pulsation_bar": (0.0, 1.0, "intake pulsation: tens of mbar"),
    "adc.sample_rate_hz": (1.0e3, 2.5e6, "simultaneous-sampling DAQ cards: up to 2.5 MS/s"),
    "adc.bits": (8, 24, "ADC resolutions"),
    "adc.range_v": (0.5, 20.0, "input ranges: +-0.5 V to +-20 V"),
    "adc.clock_error_ppm": (-1000.0, 1000.0, "crystal clocks: tens of ppm"),
    "coast_down.disc_inertia_kg_m2": (1.0e-6, 1.0, "a calibration disc: grams to kilograms at 0.1 m"),
    "coast_down.initial_speed_rpm": (60.0, 6000.0, "the rig's spin-up speed"),
    "coast_down.coulomb_nm": (0.0, 10.0, "bearing friction torque"),
    "coast_down.viscous_nm_s_per_rad": (0.0, 1.0, "viscous bearing losses"),
    "coast_down.aero_nm_s2_per_rad2": (0.0, 1.0e-3, "windage of a disc"),
    "coast_down.step_s": (5.0e-6, 1.0e-4, "the coast-down ODE step; 600 s / step rows are allocated (2.9 GB at 5 us)"),
}


def _check_value(section: str, key: str, value: Any) -> None:
    """Refuse a non-finite number, or one outside its range in :data:`_BOUNDS`, naming the key."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return
    where = f"{section}.{key}"
    if not math.isfinite(value):
        raise SimConfigError(f"{where} = {value}: must be a finite number; set a finite value")
    if where in _BOUNDS:
        lo, hi, why = _BOUNDS[where]
        if not lo <= value <= hi:
            raise SimConfigError(f"{where} = {value:g} is outside the plausible range {lo:g} .. {hi:g} ({why}); "
                                 "set a value in that range")


def _coerce(section, key, value, default):
    where = f"{section}.{key}"
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise SimConfigError(f"{where} must be true or false; set one of them")
        return value
    if isinstance(default, int):
        if isinstance(value, bool) or not isinstance(value, int):
            raise SimConfigError(f"{where} must be an integer, got {value!r}")
        return value
    if isinstance(default, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise SimConfigError(f"{where} must be a number, got {value!r}")
        return float(value)
    if isinstance(default, tuple):
        if not isinstance(value, list):
            raise SimConfigError(f"{where} must be a list")
        return tuple(float(v) if isinstance(default[0], float) else v for v in value)
    return value


def _toml_value(value: object) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, list):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"cannot write {value!r} to TOML")
