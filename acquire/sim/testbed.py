"""The simulated engine test bed: a :class:`~crankpress.acquire.sources.Source`.

``SimTestBed(speed_rpm=1000, load_nm=10, cycles=400, seed=0).blocks()`` yields, in time
order and about ``block_s`` of data per block and topic: counter edge timestamps of the
1 ppr (``"rev"``) and 360 ppr (``"deg"``) tracks, ADC codes, and the ground truth
(crank kinematics and cylinder pressure on the 1 deg true-angle grid, per-cycle
figures, the encoder's true mark angles). ``mode="coast_down"`` simulates the encoder
calibration rig instead. See docs/simulator.md for the models.

Randomness: ``numpy.random.SeedSequence(seed)`` is split into three streams - set-up
(trigger TDC, counter start, sensor gains and drifts), cycle-to-cycle combustion
variation (all cycles drawn up front), and sensor noise (drawn block by block) - so
the same seed and configuration give identical blocks, bit for bit.
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from crankpress.acquire.sim import combustion as cb
from crankpress.acquire.sim import sensors as sn
from crankpress.acquire.sim.config import AdcConfig, SimConfig, SimConfigError
from crankpress.acquire.sources import Option, Source, SourceError, SourceWarning
from crankpress.conventions import rpm_to_rad_s
from crankpress.documents import read_toml
from crankpress.engine import knock_frequency_hz
from crankpress.number_format import number
from crankpress.recording.blocks import (
    AnalogBlock,
    AnalogChannel,
    CounterBlock,
    CounterKind,
    Setpoint,
    TruthCycle,
    TruthEncoder,
    TruthKinematics,
    TruthPressure,
)
from crankpress.recording.info import RecordingKind

__all__ = ["SimTestBed"]

#: Pressure-table windows one integration call may extend through: its steps span at most
#: 1.3x the angle the window is made for (``_advance``), so more than a few means the state ran away.
_MAX_WINDOWS = 100

#: A run that has taken this many times the simulated time it needs at the set speed is
#: refused: a dynamometer-held engine turns within a few per cent of its set speed; one at a
#: tenth of it has stalled, and would make the simulation spin for minutes.
_SLOWDOWN_LIMIT = 10.0

_DEG = math.pi / 180.0

#: How far past the recording's end angle the crank train is integrated, deg: the last edge
#: and truth grid point (at the end angle) then lie inside the step record.
_END_OVERRUN_DEG = 1.0
#: Least reach of the pressure tables beyond the angle an RK4 step starts at, deg (the step's
#: stages look up to one step ahead; ``SimTestBed._step_guard_deg`` is the reach of a run).
_MIN_STEP_GUARD_DEG = 2.0


class SimTestBed(Source):
    """Simulated engine test bed (or encoder coast-down rig).

    Parameters
    ----------
    config : SimConfig, optional
        All model parameters (defaults: the paper's engine and test bed).
    speed_rpm, load_nm : float
        Test point: dyno speed set point and brake torque. For ``coast_down`` the
        initial disc speed is ``config.coast_down.initial_speed_rpm``.
    cycles : int
        Engine cycles (720 deg) recorded after the trigger.
    seed : int
        Run seed (the encoder pattern has its own ``config.encoder.seed``).
    mode : {"test_point", "motored", "coast_down"}
        ``"motored"`` (or ``config.combustion.motored``): no combustion, the dyno drives the
        engine; ``load_nm`` is then ignored and the brake torque (negative) is computed.
    block_s : float
        Data per block, s.
    keep_edge_times : bool
        Keep the exact edge times for :meth:`truth_edge_times_s` (tests; memory grows
        with the recording's length).
    keep_driveline : bool
        Keep the recorded steps' coupling twist and dynamometer torque for
        :meth:`truth_driveline` (tests; memory grows with the recording's length).
    """

    name = "sim"
    kind = RecordingKind.ENCODER
    description = "the simulated test bed (engine or encoder coast-down rig), ground truth under /truth/"
    options = (
        Option("--rpm", number(float, above=0, unit="rpm"), "speed set point, rpm (default 1000)", 1000.0),
        Option("--load", number(float, unit="N m"), "brake torque set point, Nm (default 10)", 10.0),
        Option("--cycles", number(int, at_least=1), "engine cycles (720 deg) to record (default 400)", 400),
        Option("--seed", number(int, at_least=0, at_most=2**32 - 1),
               "simulator seed; the same seed gives the same file (default 0)", 0),
        Option("--coast-down", bool, "record the encoder coast-down rig instead of the engine", False),
        Option("--motored", bool, "fuel cut: the dynamometer drives the engine at --rpm, no combustion "
                                  "(for `crankpress tdc`; --load is then ignored)", False),
        Option("--config", Path, "simulator parameters (TOML; see `crankpress sim-config`)"),
        Option("--sample-rate", number(float, above=0, unit="S/s"),
               f"ADC sample rate per channel, S/s (default: the --config file's, else "
               f"{AdcConfig.sample_rate_hz:g}; 1e3 to 2.5e6)"),
    )
    metadata_sections = ("engine", "sensors", "test_point", "simulator", "seed", "trigger_angle_deg")

    @classmethod
    def from_options(cls, *, rpm: float = 1000.0, load: float = 10.0, cycles: int = 400, seed: int = 0,
                     coast_down: bool = False, motored: bool = False, config: str | Path | None = None,
                     sample_rate: float | None = None) -> SimTestBed:
        """The test bed from its :attr:`options`: ``config`` a TOML file (``crankpress sim-config``)."""
        cfg = SimConfig() if config is None else _read_config(Path(config))
        if coast_down and motored:
            raise SourceError("--coast-down and --motored exclude each other: --coast-down records the encoder "
                              "rig (no engine), --motored the engine driven without combustion; give one")
        if sample_rate is not None:
            cfg = cfg.replace(adc=dataclasses.replace(cfg.adc, sample_rate_hz=sample_rate))
        mode = "coast_down" if coast_down else "motored" if motored else "test_point"
        missing = cfg.unrecorded_cylinders()
        indicated = cfg.engine.n_cylinders - len(missing)
        if missing and indicated > 1 and not coast_down:  # more cylinders than the [adc] channels edited for
            names = ", ".join(f'"p_cyl{c}"' for c in missing)  # (one indicated cylinder is a choice)
            warnings.warn(f"{config}: [adc] channels record no pressure of cylinder "
                          f"{', '.join(map(str, missing))} of {cfg.engine.n_cylinders} (left out of the merged "
                          f"trace); add {names} to them", SourceWarning, stacklevel=2)
        return cls(cfg, speed_rpm=rpm, load_nm=load, cycles=cycles, seed=seed, mode=mode)

    @classmethod
    def recording_stem(cls, *, rpm: float = 1000.0, load: float = 10.0, seed: int = 0, coast_down: bool = False,
                       motored: bool = False, **options: Any) -> str:
        if coast_down:
            return f"coastdown_seed{seed}"
        if motored:
            return f"sim_{rpm:g}rpm_motored_seed{seed}"
        return f"sim_{rpm:g}rpm_{load:g}Nm_seed{seed}"

    def __init__(self, config: SimConfig | None = None, *, speed_rpm: float = 1000.0,
                 load_nm: float = 10.0, cycles: int = 400, seed: int = 0,
                 mode: str = "test_point", block_s: float = 0.1, keep_edge_times: bool = False,
                 keep_driveline: bool = False) -> None:
        if mode not in ("test_point", "motored", "coast_down"):
            raise SourceError(f"mode must be 'test_point', 'motored' or 'coast_down', not {mode!r}")
        if cycles < 1 or speed_rpm <= 0 or block_s <= 0:
            raise SourceError("need cycles >= 1, speed_rpm > 0 and block_s > 0")
        cfg = config if config is not None else SimConfig()
        if mode == "test_point" and cfg.combustion.motored:
            mode = "motored"
        elif mode == "motored" and not cfg.combustion.motored:
            cfg = cfg.replace(combustion={"motored": True})
        self.config = cfg
        self.mode = mode
        self.speed_rpm = float(speed_rpm)
        self.load_nm = float(load_nm)
        self.cycles = int(cycles)
        self.seed = int(seed)
        self.block_s = float(block_s)
        self.keep_edge_times = bool(keep_edge_times)
        self.keep_driveline = bool(keep_driveline)
        self.geometry = cfg.engine.geometry()
        self._tdc = np.asarray(self.geometry.firing_tdc_deg, dtype=np.float64)
        n_cyl = self.geometry.n_cylinders

        s_setup, s_cycles, s_noise = np.random.SeedSequence(self.seed).spawn(3)
        rng = np.random.default_rng(s_setup)
        self._index_deg = float(cfg.encoder.index_angle_deg) if mode != "coast_down" else 0.0
        self.trigger_angle_deg = self._index_deg + 360.0 * float(rng.integers(0, 2))
        drawn_start = int(rng.integers(0, 2**cfg.counters.bits))
        ps = cfg.pressure_sensor
        self._gain_rel = rng.uniform(-ps.gain_error_max_rel, ps.gain_error_max_rel, n_cyl)
        self._drift = rng.normal(0.0, ps.drift_sigma_bar_per_s, n_cyl)
        self._man_phase = float(rng.uniform(0.0, 2.0 * math.pi))
        self.start_ticks = cfg.counters.start_ticks if cfg.counters.start_ticks >= 0 else drawn_start
        self._noise_seq = s_noise
        # edge jitter: a fourth stream of the run seed (the first three stay as they were)
        self._jitter_seq = np.random.SeedSequence(self.seed, spawn_key=(3,))

        enc = cfg.encoder
        self.encoder_error_deg = sn.encoder_error_pattern_deg(
            enc.ppr, enc.error_rms_deg, enc.seed, enc.harmonic_fraction, enc.n_harmonics, enc.index_on_mark,
            enc.eccentricity_deg)
        self.mark_deg = sn.mark_angles_deg(self.encoder_error_deg)

        self._theta_tab = cb.local_angle_table_deg(cfg.combustion.table_step_deg)
        self._knock_onset_deg: np.ndarray | None = None  # knocking cylinder-cycles (NaN: none), draw_knock
        self.operating_point: dict = {}
        if mode == "coast_down":
            self.trigger_angle_deg = 0.0
            self._coast = self._simulate_coast_down()
            self.duration_s = float(self._coast["t_end"])
            return

        # angles (deg, convention frame) of the pre-roll start and the recording end
        h = cfg.crank_train.step_s
        n_pre_rev = max(2, int(math.ceil(cfg.dyno.preroll_s * self.speed_rpm / 60.0)))
        self._theta_start_deg = self.trigger_angle_deg - 360.0 * n_pre_rev
        self._theta_end_deg = self.trigger_angle_deg + 720.0 * self.cycles
        self._theta_stop_deg = self._theta_end_deg + _END_OVERRUN_DEG
        # twice one step's angle at the set speed: the dynamometer holds the engine within a few
        # per cent of it (2 deg, the least, holds up to 8300 rpm with the default 20 us step)
        self._step_guard_deg = max(_MIN_STEP_GUARD_DEG, 2.0 * 6.0 * self.speed_rpm * h)
        # every cycle a table window can ask for (_advance never looks past the stop angle)
        self._k_first = int(min(self._cycle_of(self._theta_start_deg))) - 1
        k_last = int(max(self._cycle_of(self._theta_stop_deg + self._step_guard_deg)))
        n_draw = k_last - self._k_first + 1
        rng_c = np.random.default_rng(s_cycles)
        self._soc, self._dur, self._energy = cb.draw_cycle_parameters(
            rng_c, n_draw, n_cyl, cfg.combustion)
        # misfires and partial burns: a fifth stream of the run seed (the others stay as they were)
        rng_b = np.random.default_rng(np.random.SeedSequence(self.seed, spawn_key=(4,)))
        self._burn = cb.draw_burn_fractions(rng_b, self._k_first, n_draw, n_cyl, cfg.combustion)
        # knock: a sixth stream, drawn only when asked for (a recording without knock stays as it was)
        if cfg.combustion.knock_probability > 0.0 and mode == "test_point":
            rng_k = np.random.default_rng(np.random.SeedSequence(self.seed, spawn_key=(5,)))
            self._knock_onset_deg, self._knock_bar = cb.draw_knock(rng_k, self._burn, self._soc, self._dur,
                                                                   cfg.combustion)
            self.knock_frequency_hz = knock_frequency_hz(self.geometry.bore_m)
        k0_rec = int(self._cycle_of(self.trigger_angle_deg)[0]) - self._k_first
        sample = slice(k0_rec, k0_rec + min(self.cycles, 200))
        if mode == "motored":
            self._motored_operating_point()
        else:
            self.operating_point = cb.solve_operating_point(
                self.geometry, cfg.combustion, cfg.gas_exchange, cfg.crank_train,
                self.speed_rpm, self.load_nm, self._soc[sample], self._dur[sample],
                self._energy[sample] * self._burn[sample], self._theta_tab)
        cap = cfg.coupling.clutch_capacity_nm
        if 0.0 < cap <= abs(self.load_nm):
            raise SourceError(f"coupling.clutch_capacity_nm = {cap:g} N m cannot hold the brake torque of "
                              f"{self.load_nm:g} N m (the clutch would slip for ever); set a capacity above it")
        self._params = self._param_vector()
        self._h = h
        self.duration_s = self.cycles * 720.0 / (6.0 * self.speed_rpm)

    def _motored_operating_point(self) -> None:
        """Motored trace (the same every cycle) and the brake torque the dyno must give (< 0)."""
        cfg, g = self.config, self.geometry
        self._motored_trace = cb.motored_trace_bar(g, cfg.gas_exchange, cfg.motored, self._theta_tab,
                                                   self.speed_rpm, cfg.engine.crankcase_pressure_bar)
        imep_net = float(cb.cycle_metrics(g, self._theta_tab, self._motored_trace)["imep_net_bar"][0])
        friction = float(cb.friction_torque_nm(g, cfg.crank_train, self.speed_rpm))
        indicated_nm = imep_net * 1e5 * g.displacement_m3 / (4.0 * math.pi)
        self.load_nm = indicated_nm - friction
        self.operating_point = {
            "manifold_pressure_bar": cfg.motored.manifold_bar,
            "heat_nominal_j": 0.0,
            "imep_net_bar": imep_net,
            "friction_torque_nm": friction,
            "fmep_bar": friction * 4.0 * math.pi / g.displacement_m3 * 1e-5,
            "swept_volume_m3": g.swept_volume_m3,
        }

    # ---- helpers ----------------------------------------------------------------------
    def _cycle_of(self, theta_deg):
        """Cycle number of each cylinder whose window holds ``theta_deg``."""
        return np.floor((theta_deg - self._tdc + 360.0) / 720.0).astype(np.int64)

    def _param_vector(self) -> np.ndarray:
        from crankpress.acquire.sim import dynamics as dyn  # numba: imported when the simulator runs

        cfg, g = self.config, self.geometry
        p = np.zeros(dyn.N_PARAMS)
        p[dyn.P_J0] = cfg.crank_train.j0_kg_m2
        p[dyn.P_MREC] = cfg.crank_train.reciprocating_mass_kg
        p[dyn.P_R] = g.crank_radius_m
        p[dyn.P_LAM] = g.lambda_ratio
        p[dyn.P_AREA] = g.piston_area_m2
        p[dyn.P_PCC] = cfg.engine.crankcase_pressure_bar
        p[dyn.P_K] = cfg.coupling_stiffness_nm_per_rad()
        p[dyn.P_C] = cfg.coupling_damping_nm_s_per_rad()
        p[dyn.P_JD] = cfg.dyno.j_kg_m2
        j_tot = cfg.mean_engine_inertia_kg_m2() + cfg.dyno.j_kg_m2
        kp = 2.0 * math.pi * cfg.dyno.bandwidth_hz * j_tot
        p[dyn.P_KP] = kp
        p[dyn.P_KI] = 2.0 * math.pi * cfg.dyno.integral_hz * kp
        p[dyn.P_TAU] = cfg.dyno.torque_lag_s
        p[dyn.P_OMSET] = rpm_to_rad_s(self.speed_rpm)
        p[dyn.P_F0] = cfg.crank_train.fmep_c0_bar
        p[dyn.P_F1] = cfg.crank_train.fmep_c1_bar
        p[dyn.P_F2] = cfg.crank_train.fmep_c2_bar
        p[dyn.P_VD] = g.displacement_m3
        p[dyn.P_TSTEP] = cfg.combustion.table_step_deg
        cp = cfg.coupling
        p[dyn.P_LASH] = 0.5 * cp.lash_deg * _DEG
        p[dyn.P_STOP] = (0.5 * cp.lash_deg + cp.stop_twist_deg) * _DEG if cp.stop_twist_deg > 0.0 else 0.0
        p[dyn.P_K2] = cp.stop_stiffness_ratio * p[dyn.P_K]
        p[dyn.P_HYST] = cp.hysteresis_nm
        p[dyn.P_HRATE] = dyn.HYSTERESIS_RATE_RAD_S
        p[dyn.P_JR] = cfg.damper.inertia_kg_m2
        p[dyn.P_KR] = cfg.damper_stiffness_nm_per_rad()
        p[dyn.P_CR] = cfg.damper_damping_nm_s_per_rad()
        p[dyn.P_CLUTCH] = cfg.coupling.clutch_capacity_nm
        return p

    def _generate_cycles(self, ks: list[int]) -> None:
        """Pressure tables (and truth figures) of engine cycles ``ks``, into the cache."""
        if not ks:
            return
        n_cyl = self.geometry.n_cylinders
        idx = np.asarray(ks) - self._k_first
        if idx.min() < 0 or idx.max() >= self._soc.shape[0]:
            raise RuntimeError(f"simulator asked for engine cycles {min(ks)}..{max(ks)} beyond the drawn "
                               f"{self._k_first}..{self._k_first + self._soc.shape[0] - 1}")
        op = self.operating_point
        if self.mode == "motored":
            p = np.repeat(self._motored_trace, idx.size * n_cyl, axis=0)
            soc = dur = np.full(idx.size * n_cyl, np.nan)
            released = np.zeros(idx.size * n_cyl)
        else:
            soc, dur = self._soc[idx].ravel(), self._dur[idx].ravel()
            heat = op["heat_nominal_j"] * (self._energy[idx] * self._burn[idx]).ravel()
            p = cb.pressure_traces_bar(self.geometry, self.config.combustion,
                                       self.config.gas_exchange, self._theta_tab,
                                       op["manifold_pressure_bar"], heat, soc, dur)
            gx, comb = self.config.gas_exchange, self.config.combustion
            released = heat * cb.wiebe_fraction(gx.evo_deg, soc, dur, comb.wiebe_a, comb.wiebe_m)
            misfired = self._burn[idx].ravel() == 0.0  # no start, no duration of a combustion that is not there
            soc, dur = np.where(misfired, np.nan, soc), np.where(misfired, np.nan, dur)
        met = cb.cycle_metrics(self.geometry, self._theta_tab, p)
        p = p.reshape(len(ks), n_cyl, -1)
        for j, k in enumerate(ks):
            self._tables[k] = p[j]
            for c in range(n_cyl):
                r = j * n_cyl + c
                self._cycle_truth[(k, c)] = (
                    float(met["pmax_bar"][r]), float(met["theta_pmax_deg"][r]),
                    float(met["imep_net_bar"][r]), float(met["imep_gross_bar"][r]),
                    float(met["pmep_bar"][r]), float(released[r]), float(soc[r]),
                    float(dur[r]))

    def _window(self, lo_deg: float, hi_deg: float) -> tuple:
        """Tables covering every cylinder's cycle at angles ``lo..hi``; and their limit."""
        ka = int(self._cycle_of(lo_deg).min())
        kb = int(self._cycle_of(hi_deg).max()) + 1
        self._generate_cycles([k for k in range(ka, kb) if k not in self._tables])
        for k in [k for k in self._tables if k < ka - 1]:
            del self._tables[k]
        tabs = np.ascontiguousarray(np.stack([self._tables[k] for k in range(ka, kb)]))
        limit_deg = float(np.min(720.0 * (kb - 1) + self._tdc + 360.0)) - self._step_guard_deg
        return tabs, ka, limit_deg

    def _advance(self, y, n_steps, stop_deg, rec):
        """Integrate up to ``n_steps`` or until ``stop_deg`` (extending the table window as needed).

        The window reaches 1.3x the angle the current speed turns in ``n_steps`` ahead, but never
        further than ``stop_deg`` + the step guard: the integration ends in the step that crosses
        ``stop_deg``, so tables past it are never read (and past the recording's stop angle they
        are not drawn). Returns (rows filled - 1, tabs, k0) with a window valid for all rows.
        """
        from crankpress.acquire.sim import dynamics as dyn

        lo = float(y[0] / _DEG)
        span = abs(float(y[1])) / _DEG * n_steps * self._h * 1.3 + 30.0
        reach = stop_deg + self._step_guard_deg
        tabs, k0, limit = self._window(lo - 1.0, min(lo + span, reach))
        done = 0
        for _ in range(_MAX_WINDOWS):
            stop = min(limit, stop_deg) * _DEG
            n = dyn._integrate(y, self._h, n_steps - done, stop, self._params, self._tdc,
                               tabs, k0, rec[:, done:])
            done += n
            if not np.all(np.isfinite(y)):
                raise SourceError(self._not_turning("the crank-train integration diverged (a non-finite state)"))
            if done >= n_steps or y[0] >= stop_deg * _DEG:
                return done, tabs, k0
            tabs, k0, limit = self._window(lo - 1.0, min(float(y[0] / _DEG) + span, reach))
        raise SourceError(self._not_turning(f"one step of {n_steps} RK4 steps ran past {_MAX_WINDOWS} "
                                            "pressure-table windows"))

    def _not_turning(self, what: str) -> str:
        """The message of a simulation that cannot go on with this configuration."""
        return (f"the simulated engine cannot run with this configuration at {self.speed_rpm:g} rpm, "
                f"{self.load_nm:g} N m: {what}; check the [engine], [crank_train], [coupling] and [dyno] "
                "values of the --config file (`crankpress sim-config` writes the defaults)")

    def _check_progress(self, t_s: float, expected_s: float, phase: str) -> None:
        """Refuse a run that has taken :data:`_SLOWDOWN_LIMIT` times the simulated time it should:
        the engine turns at a fraction of its set speed (stalled, or turning backwards against
        the dynamometer), so the simulation would never reach its end."""
        if t_s > _SLOWDOWN_LIMIT * expected_s + 1.0:
            raise SourceError(self._not_turning(
                f"after {t_s:.1f} s of simulated time the {phase} has not reached its end, which takes "
                f"{expected_s:.1f} s at the set speed (the engine stalls or turns far below it)"))

    # ---- metadata ---------------------------------------------------------------------
    def _analog_channels(self) -> tuple:
        adc = self.config.adc
        vpc = 2.0 * adc.range_v / (1 << adc.bits)
        chans = []
        for name in adc.channels:
            if name in ("p_man", "p_exh"):  # the exhaust sensor: the manifold's model at the exhaust pressure
                ms = self.config.manifold_sensor
                chans.append(AnalogChannel(name, "bar", vpc, 0.0, ms.bar_per_volt, ms.offset_bar,
                                           "manifold absolute pressure" if name == "p_man" else
                                           "exhaust absolute pressure"))
            else:
                chans.append(AnalogChannel(name, "bar", vpc, 0.0,
                                           self.config.pressure_sensor.bar_per_volt, 0.0,
                                           f"piezo + charge amplifier, cylinder {name[5:]}"))
        return tuple(chans)

    def metadata(self) -> dict:
        cfg = self.config
        adc_chans = [] if self.mode == "coast_down" else [
            {"name": c.name, "unit": c.unit, "volts_per_code": c.volts_per_code,
             "volts_offset": c.volts_offset, "unit_per_volt": c.unit_per_volt,
             "unit_offset": c.unit_offset, "sensor": c.sensor,
             "relative": c.name not in ("p_man", "p_exh")} for c in self._analog_channels()]
        tp = {"mode": self.mode, "speed_rpm": self.speed_rpm, "load_nm": self.load_nm,
              "cycles": self.cycles, "duration_s": self.duration_s}
        if self.mode == "coast_down":
            tp.update(speed_rpm=cfg.coast_down.initial_speed_rpm, load_nm=0.0,
                      disc_inertia_kg_m2=cfg.coast_down.disc_inertia_kg_m2)
        tp.update(self.operating_point)
        tp.update(self._combustion_events())
        tp.update(self._knock_events())
        engine = self.geometry.to_dict()
        engine["crankcase_pressure_bar"] = cfg.engine.crankcase_pressure_bar
        return {
            "engine": engine,
            "sensors": {
                "adc": {"channels": adc_chans, "sample_rate_hz": cfg.adc.sample_rate_hz,
                        "bits": cfg.adc.bits, "range_v": cfg.adc.range_v},
                "encoder": {"ppr": cfg.encoder.ppr, "index_ppr": 1,
                            "index_angle_deg": self._index_deg, "serial": f"sim-{cfg.encoder.seed}"},
                "counters": {"timebase_hz": cfg.counters.timebase_hz,
                             "bits": cfg.counters.bits, "kind": "edge_timestamp",
                             "channels": {"rev": "1 ppr", "deg": f"{cfg.encoder.ppr} ppr"},
                             "start_ticks": int(self.start_ticks)},
            },
            "test_point": tp,
            "simulator": cfg.to_dict(),
            "seed": self.seed,
            "trigger_angle_deg": self.trigger_angle_deg,
        }

    # ---- blocks -------------------------------------------------------------------------
    def blocks(self) -> Iterator:
        self._edge_times: dict = {}
        self._driveline: list = []
        self._jitter_rng = np.random.default_rng(self._jitter_seq)
        if self.mode == "coast_down":
            yield from self._blocks_coast_down()
        else:
            yield from self._blocks_test_point()

    def truth_edge_times_s(self, channel: str) -> np.ndarray:
        """Exact (unquantised) edge times, s after the trigger, of the last run of
        :meth:`blocks` (``"rev"`` or ``"deg"``); for tests and evaluation only, kept only
        with ``keep_edge_times=True`` (a recording's memory must not grow with its length)."""
        if not self.keep_edge_times:
            raise ValueError("truth_edge_times_s needs SimTestBed(..., keep_edge_times=True)")
        parts = self._edge_times.get(channel, [])
        return np.concatenate(parts) if parts else np.empty(0)

    def truth_driveline(self) -> dict[str, np.ndarray]:
        """The driveline at every RK4 step of the last run of :meth:`blocks` after the trigger:
        ``t_s`` (s after the trigger), ``twist_rad`` (dyno angle - engine angle), ``twist_rate_rad_s``,
        ``dyno_torque_nm`` (the brake torque), ``slip_rad`` (the clutch's), ``dyno_speed_rad_s``; kept only with
        ``keep_driveline=True`` (tests)."""
        if not self.keep_driveline:
            raise ValueError("truth_driveline needs SimTestBed(..., keep_driveline=True)")
        parts = self._driveline
        return {key: np.concatenate([q[i] for q in parts]) if parts else np.empty(0) for i, key in
                enumerate(("t_s", "twist_rad", "twist_rate_rad_s", "dyno_torque_nm", "slip_rad",
                                                    "dyno_speed_rad_s"))}

    def _counter_block(self, channel, first_edge, t_s):
        if self.keep_edge_times:
            self._edge_times.setdefault(channel, []).append(np.asarray(t_s, dtype=np.float64))
        c = self.config.counters
        if c.jitter_ns > 0.0:  # the edges stay in order: jitter is far below a mark pitch
            t_s = np.sort(t_s + self._jitter_rng.normal(0.0, 1e-9 * c.jitter_ns, len(t_s)))
        return CounterBlock(channel, CounterKind.EDGE_TIMESTAMP, c.timebase_hz, c.bits,
                            first_edge, sn.latch_ticks(t_s, self.start_ticks,
                                                       c.timebase_hz, c.bits),
                            float(t_s[0]))

    def _edge_targets_deg(self, a_deg, b_deg, include_a):
        """Index and fine-mark angles (deg) in ``(a, b]`` (``[a, b]`` if include_a)."""
        r0, r1 = int(math.floor(a_deg / 360.0)) - 1, int(math.floor(b_deg / 360.0)) + 1
        revs = 360.0 * np.arange(r0, r1 + 1, dtype=np.float64) + self._index_deg
        marks = (revs[:, None] + self.mark_deg[None, :]).ravel()
        sel = (marks >= a_deg) if include_a else (marks > a_deg)
        rsel = (revs >= a_deg) if include_a else (revs > a_deg)
        return revs[rsel & (revs <= b_deg)], marks[sel & (marks <= b_deg)]

    def _blocks_test_point(self) -> Iterator:
        from crankpress.acquire.capture import raise_if_stop_requested
        from crankpress.acquire.sim import dynamics as dyn

        cfg = self.config
        h = self._h
        n_cyl = self.geometry.n_cylinders
        self._tables: dict = {}
        self._cycle_truth: dict = {}
        self._noise_rng = np.random.default_rng(self._noise_seq)
        yield Setpoint(0.0, self.speed_rpm, self.load_nm, self.mode)
        yield TruthEncoder(self.mark_deg.copy(), 0.0)

        # initial state: steady speed, coupling wound up by the brake torque (its static twist)
        om = rpm_to_rad_s(self.speed_rpm)
        th0 = self._theta_start_deg * _DEG
        twist0 = dyn.static_twist_rad(-self.load_nm, self._params)
        # the damper ring turns with the crank, untwisted
        y = np.array([th0, om, th0 + twist0, om, self.load_nm, self.load_nm, th0, om, 0.0])
        block_steps = max(1, int(round(self.block_s / h)))
        rec = np.empty((dyn.N_REC, block_steps + 1))
        trig = self.trigger_angle_deg
        preroll_expected_s = (trig * _DEG - th0) / om
        steps = 0
        while True:  # pre-roll, not recorded
            n, tabs, k0 = self._advance(y, block_steps, trig, rec)
            steps += n
            if y[0] >= trig * _DEG:
                break
            raise_if_stop_requested()  # nothing is yielded before the trigger: see a stop here
            self._check_progress(steps * h, preroll_expected_s, "pre-roll")
        # land exactly on the trigger: partial RK4 step from the last row before it
        tt = np.empty(1)
        dyn._crossing_times(np.array([trig * _DEG]), h, n + 1, rec[0], rec[1], tt)
        i = min(int(tt[0] / h), n - 1)
        y = rec[[0, 1, 3, 4, 5, 6, 7, 8, 9], i].copy()
        dyn._rk4_partial(y, tt[0] - i * h, self._params, self._tdc, tabs, k0)
        y[0] = trig * _DEG

        adc = cfg.adc
        fs_true = adc.sample_rate_hz * (1.0 + 1e-6 * adc.clock_error_ppm)
        chans = self._analog_channels()
        ps, ms = cfg.pressure_sensor, cfg.manifold_sensor
        end_deg = self._theta_end_deg
        p_reset = None
        n_edges = {"rev": 0, "deg": 0}
        n_samples, step0, first = 0, 0, True
        a_deg = trig
        while True:
            n, tabs, k0 = self._advance(y, block_steps, self._theta_stop_deg, rec)
            t0 = step0 * h
            last = rec[0, n] >= end_deg * _DEG
            if self.keep_driveline:
                self._driveline.append((t0 + h * np.arange(n), rec[3, :n] - rec[0, :n], rec[4, :n] - rec[1, :n],
                                        rec[5, :n].copy(), rec[9, :n].copy(),
                                        rec[4, :n].copy()))
            b_deg = end_deg if last else float(rec[0, n] / _DEG)
            if p_reset is None:
                p_reset = np.empty((1, n_cyl))
                dyn._pressures_at(np.array([trig]), self._tdc, tabs, k0,
                                  cfg.combustion.table_step_deg, p_reset)
                p_reset = p_reset[0]
            out = []
            # encoder edges
            rev_deg, deg_deg = self._edge_targets_deg(a_deg, b_deg, first)
            for chan, ang in (("rev", rev_deg), ("deg", deg_deg)):
                if ang.size:
                    tr = np.empty(ang.size)
                    dyn._crossing_times(ang * _DEG, h, n + 1, rec[0], rec[1], tr)
                    out.append(self._counter_block(chan, n_edges[chan], t0 + tr))
                    n_edges[chan] += ang.size
            # truth grid (1 deg) and cycle truth
            g0 = math.ceil(a_deg) if first else math.floor(a_deg) + 1
            grid = np.arange(g0, math.floor(b_deg) + 1, dtype=np.float64)
            t_end_rec = None
            if grid.size:
                tg = np.empty(grid.size)
                dyn._crossing_times(grid * _DEG, h, n + 1, rec[0], rec[1], tg)
                omg, alg = np.empty(grid.size), np.empty(grid.size)
                dyn._truth_at_angles(grid * _DEG, tg, h, rec[:, :n + 1], self._params,
                                     self._tdc, tabs, k0, omg, alg)
                pg = np.empty((grid.size, n_cyl))
                dyn._pressures_at(grid, self._tdc, tabs, k0,
                                  cfg.combustion.table_step_deg, pg)
                out.append(TruthKinematics(float(grid[0]), 1.0, t0 + tg, omg, alg,
                                           float(t0 + tg[0])))
                out.append(TruthPressure(float(grid[0]), 1.0, pg.astype(np.float32),
                                         float(t0 + tg[0])))
                if last:
                    t_end_rec = float(t0 + tg[-1])
                out.extend(self._truth_cycles(grid, t0 + tg, trig, end_deg))
            # ADC samples in [t0, t_chunk_end) (last chunk: up to the end angle)
            if t_end_rec is not None:
                n_b = int(math.floor(t_end_rec * fs_true + 1e-9)) + 1
            else:
                n_b = int(math.ceil((step0 + n) * h * fs_true - 1e-9))
            if n_b > n_samples and adc.channels:
                ts = np.arange(n_samples, n_b, dtype=np.float64) / fs_true
                th = dyn._theta_at_times(ts - t0, h, n + 1, rec[0], rec[1])
                th_deg = th / _DEG
                pc = np.empty((ts.size, n_cyl))
                dyn._pressures_at(th_deg, self._tdc, tabs, k0,
                                  cfg.combustion.table_step_deg, pc)
                noise = self._noise_rng.standard_normal((ts.size, len(chans)),
                                                        dtype=np.float32)
                if ps.thermal_shock_bar > 0.0 and self.mode == "test_point":  # what the sensor feels
                    pc += sn.thermal_shock_bar(th_deg, self._tdc, self._soc, self._energy * self._burn,
                                               self._k_first, ps.thermal_shock_bar, ps.thermal_shock_time_s,
                                               6.0 * self.speed_rpm)
                if self._knock_onset_deg is not None:
                    comb = cfg.combustion
                    pc += sn.knock_bar(th_deg, self._tdc, self._knock_onset_deg, self._knock_bar, self._k_first,
                                       self.knock_frequency_hz, comb.knock_decay_s, comb.knock_rise_s,
                                       6.0 * self.speed_rpm)
                if ps.offset_step_bar != 0.0:  # every sensor's offset jumps at offset_step_time_s
                    pc += np.where(ts >= ps.offset_step_time_s, ps.offset_step_bar, 0.0)[:, None]
                volts = np.empty((ts.size, len(chans)))
                for j, ch in enumerate(chans):
                    if ch.name == "p_man":
                        volts[:, j] = sn.manifold_volts(
                            self.operating_point["manifold_pressure_bar"], th_deg, ts, ms,
                            noise[:, j], self._man_phase)
                    elif ch.name == "p_exh":
                        volts[:, j] = sn.manifold_volts(cfg.gas_exchange.exhaust_pressure_bar, th_deg, ts, ms,
                                                        noise[:, j], self._man_phase + 1.0)
                    else:
                        c = int(ch.name[5:]) - 1
                        volts[:, j] = sn.piezo_volts(
                            pc[:, c], p_reset[c], ts, ps.bar_per_volt, self._gain_rel[c],
                            self._drift[c], ps.noise_bar, ps.clip_v, noise[:, j])
                codes = sn.adc_codes(volts, adc.bits, adc.range_v)
                out.append(AnalogBlock(chans, adc.sample_rate_hz, n_samples, codes,
                                       n_samples / adc.sample_rate_hz))
                n_samples = n_b
            out.sort(key=lambda b: b.time_s)
            yield from out
            if last:
                return
            step0 += n
            self._check_progress(step0 * h, self.duration_s or 0.0, "recording")
            a_deg = b_deg
            first = False
            rec[:, 0] = rec[:, n]

    def _recorded(self, k: int, c: int) -> bool:
        """Whether cycle ``k`` of cylinder index ``c`` has its whole 720 deg window in the recording
        (the cylinder-cycles with a ``TruthCycle``)."""
        ang = 720.0 * k + self._tdc[c]
        return bool(ang - 360.0 >= self.trigger_angle_deg and ang + 360.0 <= self._theta_end_deg)

    def _combustion_events(self) -> dict:
        """``misfires`` and ``partial_burns``: [cycle, cylinder] of the recorded cylinder-cycles that
        released no heat or only ``partial_burn_fraction`` of it (only if either is configured)."""
        comb = self.config.combustion
        if self.mode != "test_point" or not (comb.misfire_probability > 0.0 or comb.misfire_every > 0
                                             or comb.partial_burn_probability > 0.0):
            return {}
        out: dict = {"misfires": [], "partial_burns": []}
        for j, c in zip(*np.nonzero(self._burn < 1.0)):
            k = int(j) + self._k_first
            if self._recorded(k, int(c)):
                out["misfires" if self._burn[j, c] == 0.0 else "partial_burns"].append([k, int(c) + 1])
        return out

    def _knock_events(self) -> dict:
        """``knocks``: [cycle, cylinder, onset deg after firing TDC, MAPO bar] of the recorded
        cylinder-cycles that knock, and ``knock_frequency_hz`` (only with knock configured)."""
        if self._knock_onset_deg is None:
            return {}
        knocks = []
        for j, c in zip(*np.nonzero(np.isfinite(self._knock_onset_deg))):
            k = int(j) + self._k_first
            if self._recorded(k, int(c)):
                knocks.append([k, int(c) + 1, float(self._knock_onset_deg[j, c]), float(self._knock_bar[j, c])])
        return {"knocks": knocks, "knock_frequency_hz": self.knock_frequency_hz}

    def _truth_cycles(self, grid_deg, t_grid, trig, end_deg):
        out = []
        for c in range(self.geometry.n_cylinders):
            tdc = self._tdc[c]
            ks = np.unique(np.floor((grid_deg - tdc + 360.0) / 720.0).astype(np.int64))
            for k in ks:
                ang = 720.0 * k + tdc
                if not self._recorded(int(k), c):
                    continue
                j = np.searchsorted(grid_deg, ang)
                if j >= grid_deg.size or grid_deg[j] != ang:
                    continue
                v = self._cycle_truth[(int(k), c)]
                out.append(TruthCycle(int(k), c + 1, float(ang), v[0], v[1], v[2], v[3],
                                      v[4], v[5], v[6], v[7], float(t_grid[j])))
        return out

    # ---- coast-down rig -----------------------------------------------------------------
    def _simulate_coast_down(self) -> dict:
        from crankpress.acquire.sim import dynamics as dyn

        cd = self.config.coast_down
        om0 = rpm_to_rad_s(cd.initial_speed_rpm)
        y = np.array([0.0, om0])
        n_max = int(600.0 / cd.step_s)
        rec = np.empty((3, n_max + 1))
        n = dyn._integrate_disc(y, cd.step_s, n_max, cd.disc_inertia_kg_m2, cd.coulomb_nm,
                                cd.viscous_nm_s_per_rad, cd.aero_nm_s2_per_rad2, rec)
        rec = rec[:, :n + 1]
        # stop point: omega crosses zero in the last step (linear in omega there)
        w0, w1 = rec[1, n - 1], rec[1, n]
        s = w0 / (w0 - w1) if w1 < 0 else 1.0
        t_stop = (n - 1 + s) * cd.step_s
        rec[0, n] = rec[0, n - 1] + 0.5 * w0 * s * cd.step_s
        rec[1, n] = 0.0
        theta_stop_deg = rec[0, n] / _DEG
        rev_deg, deg_deg = self._edge_targets_deg(0.0, theta_stop_deg - 1e-9, True)
        grid = np.arange(0.0, math.floor(theta_stop_deg - 1e-9) + 1.0)
        res = {"t_stop": t_stop, "theta_stop_deg": theta_stop_deg}
        for key, ang in (("rev", rev_deg), ("deg", deg_deg), ("grid", grid)):
            tr = np.empty(ang.size)
            dyn._crossing_times(ang * _DEG, cd.step_s, n + 1, rec[0], rec[1], tr)
            res[key] = tr
        i = np.minimum((res["grid"] / cd.step_s).astype(np.int64), n - 1)
        sfr = res["grid"] / cd.step_s - i
        om_g = np.empty(grid.size)
        for q in range(grid.size):  # small (a few thousand points)
            om_g[q] = dyn._hermite(rec[1, i[q]], rec[1, i[q] + 1], rec[2, i[q]],
                                   rec[2, i[q] + 1], cd.step_s, sfr[q])[0]
        w = np.maximum(om_g, 0.0)
        res["grid_deg"] = grid
        res["omega"] = om_g
        res["alpha"] = -(cd.coulomb_nm + cd.viscous_nm_s_per_rad * w
                         + cd.aero_nm_s2_per_rad2 * w * w) / cd.disc_inertia_kg_m2
        res["t_end"] = float(max(res["deg"][-1], res["rev"][-1]))
        return res

    def _blocks_coast_down(self) -> Iterator:
        cd = self.config.coast_down
        r = self._coast
        yield Setpoint(0.0, cd.initial_speed_rpm, 0.0, "coast_down")
        yield TruthEncoder(self.mark_deg.copy(), 0.0)
        n_blocks = int(math.floor(r["t_end"] / self.block_s)) + 1
        counts = {"rev": 0, "deg": 0, "grid": 0}
        for b in range(n_blocks):
            t_hi = (b + 1) * self.block_s if b < n_blocks - 1 else math.inf
            out = []
            for key in ("rev", "deg", "grid"):
                t = r[key]
                j0 = counts[key]
                j1 = int(np.searchsorted(t, t_hi, side="left"))
                if j1 <= j0:
                    continue
                if key == "grid":
                    out.append(TruthKinematics(float(r["grid_deg"][j0]), 1.0,
                                               t[j0:j1].copy(), r["omega"][j0:j1].copy(),
                                               r["alpha"][j0:j1].copy(), float(t[j0])))
                else:
                    out.append(self._counter_block(key, j0, t[j0:j1]))
                counts[key] = j1
            out.sort(key=lambda blk: blk.time_s)
            yield from out


def _read_config(path: Path) -> SimConfig:
    """A simulator configuration file; unreadable, non-TOML or empty files are SourceErrors naming it."""
    try:
        data = read_toml(path)
        if not data:
            raise SourceError(f"{path}: the simulator configuration is empty; "
                              "`crankpress sim-config -o FILE` writes a complete one")
        return SimConfig.from_dict(data, origin=str(path))
    except FileNotFoundError:
        raise SourceError(f"{path}: no such file") from None
    except SimConfigError as exc:  # names the file and the key already
        raise SourceError(str(exc)) from exc
    except (OSError, ValueError) as exc:  # TOMLDecodeError and UnicodeDecodeError are ValueErrors
        raise SourceError(f"{path}: cannot read the simulator configuration: {exc}; fix the file, or write a "
                          "new one with `crankpress sim-config -o FILE`") from exc
