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
    """Torsional spring-damper between flywheel and dynamometer."""

    #: First torsional mode the stiffness is chosen for, Hz (ignored if stiffness set).
    mode_hz: float = 16.5
    damping_ratio: float = 0.07
    #: Explicit stiffness, N m/rad; 0 = derive from mode_hz.
    stiffness_nm_per_rad: float = 0.0
    #: Explicit damping, N m s/rad; 0 = derive from damping_ratio.
    damping_nm_s_per_rad: float = 0.0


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
    dyno: DynoConfig = field(default_factory=DynoConfig)
    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    counters: CounterConfig = field(default_factory=CounterConfig)
    pressure_sensor: PressureSensorConfig = field(default_factory=PressureSensorConfig)
    manifold_sensor: ManifoldSensorConfig = field(default_factory=ManifoldSensorConfig)
    adc: AdcConfig = field(default_factory=AdcConfig)
    coast_down: CoastDownConfig = field(default_factory=CoastDownConfig)

    def __post_init__(self):
        self.engine.geometry()  # validates geometry
        n = self.engine.n_cylinders
        allowed = {f"p_cyl{i + 1}" for i in range(n)} | {"p_man"}
        for name in self.adc.channels:
            if name not in allowed:
                raise SimConfigError(
                    f"adc.channels: unknown channel {name!r}; allowed: {sorted(allowed)}")
        if len(self.adc.channels) > 8:
            raise SimConfigError("adc.channels: the ADC has at most 8 channels")
        if not 1.0e3 <= self.adc.sample_rate_hz <= 2.5e6:
            raise SimConfigError("adc.sample_rate_hz must lie in [1e3, 2.5e6]")
        if not -360.0 < self.encoder.index_angle_deg < 360.0:
            raise SimConfigError("encoder.index_angle_deg must lie in (-360, 360) deg")
        if not 0.0 <= self.encoder.error_rms_deg <= 0.1:
            raise SimConfigError("encoder.error_rms_deg must lie in [0, 0.1]")
        if not 0.0 <= self.counters.jitter_ns <= 1.0e5:
            raise SimConfigError("counters.jitter_ns must lie in [0, 1e5] ns")
        mot = self.motored
        if not (0.2 <= mot.manifold_bar <= 3.0 and 200.0 <= mot.ivc_temperature_k <= 600.0
                and 250.0 <= mot.wall_temperature_k <= 700.0 and mot.woschni_c1 > 0.0
                and mot.heat_transfer_scale >= 0.0 and mot.blowby_area_mm2 >= 0.0
                and 0.0 < mot.blowby_discharge_coefficient <= 1.0):
            raise SimConfigError(
                "[motored]: need 0.2 <= manifold_bar <= 3 bar, 200 <= ivc_temperature_k <= 600 K, "
                "250 <= wall_temperature_k <= 700 K, woschni_c1 > 0, heat_transfer_scale >= 0, "
                "blowby_area_mm2 >= 0 and 0 < blowby_discharge_coefficient <= 1")
        if self.counters.start_ticks >= 2**self.counters.bits:
            raise SimConfigError("counters.start_ticks must be < 2**bits (or -1)")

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
                        f"{origin}: unknown key '{sec_name}.{key}'; known keys of "
                        f"[{sec_name}]: {', '.join(fields)}")
                kwargs[key] = _coerce(sec_name, key, value, fields[key].default)
            sections[sec_name] = sec_cls(**kwargs)
        return cls(**sections)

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


def _coerce(section, key, value, default):
    where = f"{section}.{key}"
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise SimConfigError(f"{where} must be true or false")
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
