"""The analogue signal of a crank tooth-wheel pickup, sampled by an ADC.

Each tooth passing the pickup is a Gaussian bump of magnetic flux in crank angle,
``h(theta) = sum_k a_k exp(-(theta - theta_k)^2 / (2 s^2))`` with ``s = width * pitch``:

* ``kind = "inductive"`` (variable reluctance): the voltage is ``dh/dt``, so it grows with
  speed (``amplitude_v`` at ``reference_rpm``); each tooth gives a positive then a negative
  peak, and the falling zero crossing lies exactly on the tooth centre ``theta_k``;
* ``kind = "hall"`` (linear Hall / magnetoresistive): the voltage is ``amplitude_v * h``,
  independent of speed.

Imperfections of real wheels and pickups:

* the tooth beside the gap (position ``teeth - missing - 1``, the last before it) is
  attenuated to ``attenuation`` of full height and moved towards the gap by a per-revolution
  amount drawn so that the gap period ratio (gap / previous period) is uniform in
  ``gap_ratio_range``; ``split = True`` splits it into two humps (two edges);
* DC offset, white noise, slow sinusoidal amplitude drift;
* an int16 ADC (:func:`adc_codes`).

The crank angle over time comes from ground-truth kinematics on an angle grid (times and
speeds, as :class:`~crankpress.recording.blocks.TruthKinematics` of the test bed): the time
of a sample is turned into an angle by inverting the cubic Hermite in angle that
:func:`crankpress.acquire.sim.ecu.tooth_times_from_truth` uses. The tooth times returned
with the signal are the truth an importer must recover.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from crankpress.recording.blocks import TruthKinematics
from crankpress.wheel import Wheel

__all__ = ["PickupConfig", "PickupSignal", "pickup_signal", "pickup_from_truth", "ramp_kinematics",
           "adc_codes"]


@dataclass(frozen=True)
class PickupConfig:
    """A tooth wheel and its pickup (all angles crank deg, convention frame)."""

    teeth: int = 60
    missing: int = 2
    #: Angle of position 0 (the first tooth after the gap), deg.
    first_tooth_deg: float = 78.0
    kind: str = "inductive"
    #: The wheel as a :mod:`crankpress.wheel` pattern (``"36-2-1"`` ...); sets teeth and missing.
    #: The tooth beside the gap is the last one before the reference gap.
    pattern: str = ""
    #: Peak voltage of a full tooth (inductive: at ``reference_rpm``), V.
    amplitude_v: float = 2.0
    reference_rpm: float = 1000.0
    #: Gaussian flux width as a fraction of the pitch.
    width: float = 0.16
    #: Height of the tooth beside the gap relative to a full tooth.
    attenuation: float = 0.45
    #: Range of the gap period ratio (gap / previous period), drawn per revolution.
    gap_ratio_range: tuple = (2.5, 5.0)
    #: Split the tooth beside the gap into two humps (two edges instead of one).
    split: bool = False
    offset_v: float = 0.3
    noise_v: float = 0.01
    #: Relative amplitude drift (sinusoidal) and its period.
    drift_rel: float = 0.1
    drift_period_s: float = 1.7
    seed: int = 0

    def __post_init__(self):
        if self.pattern:
            w = Wheel.from_pattern(self.pattern)
            object.__setattr__(self, "teeth", w.positions)
            object.__setattr__(self, "missing", w.missing)
        if self.kind not in ("inductive", "hall"):
            raise ValueError(f"PickupConfig.kind must be 'inductive' or 'hall', not {self.kind!r}")
        if not self.pattern and not (self.teeth >= 8 and 1 <= self.missing <= self.teeth // 4):
            raise ValueError(f"PickupConfig needs teeth >= 8 and 1 <= missing <= teeth/4, "
                             f"got {self.teeth}-{self.missing}")
        lo, hi = self.gap_ratio_range
        if not 1.0 < lo <= hi:
            raise ValueError(f"PickupConfig.gap_ratio_range must be 1 < lo <= hi, got {self.gap_ratio_range}")

    @property
    def wheel(self) -> Wheel:
        """The wheel (:class:`~crankpress.wheel.Wheel`)."""
        return Wheel.from_pattern(self.pattern) if self.pattern else Wheel.missing_tooth(self.teeth, self.missing)


@dataclass(frozen=True)
class PickupSignal:
    """A sampled pickup signal and its truth.

    ``volts[j]`` is sampled at ``t0_s + j / sample_rate_hz``. ``tooth_t_s`` / ``tooth_deg`` /
    ``position`` are the time, angle and wheel position (0 = first after the gap) of every
    tooth centre inside the record (the split tooth counts once, at its centre).
    """

    volts: np.ndarray
    sample_rate_hz: float
    t0_s: float
    tooth_t_s: np.ndarray
    tooth_deg: np.ndarray
    position: np.ndarray
    gap_ratio: np.ndarray  # drawn gap ratio of each revolution, indexed by revolution number

    @property
    def t_s(self) -> np.ndarray:
        return self.t0_s + np.arange(self.volts.size) / self.sample_rate_hz


def _hermite_time(theta, t, om_deg_s, ang):
    """t(ang) by the cubic Hermite in angle (dt/dtheta = 1/omega) on the grid."""
    i = np.clip(np.searchsorted(theta, ang, side="right") - 1, 0, theta.size - 2)
    h = theta[i + 1] - theta[i]
    s = (ang - theta[i]) / h
    return ((2 * s**3 - 3 * s**2 + 1) * t[i] + (s**3 - 2 * s**2 + s) * h / om_deg_s[i]
            + (-2 * s**3 + 3 * s**2) * t[i + 1] + (s**3 - s**2) * h / om_deg_s[i + 1])


def _angle_at(theta, t, om_deg_s, ts):
    """Inverse of :func:`_hermite_time`: angle and speed (deg/s) at the times ``ts``."""
    i = np.clip(np.searchsorted(t, ts, side="right") - 1, 0, t.size - 2)
    h = theta[i + 1] - theta[i]
    s = (ts - t[i]) / (t[i + 1] - t[i])  # start: linear in time
    for _ in range(4):  # Newton on the Hermite t(s) = ts
        s2, s3 = s * s, s * s * s
        f = ((2 * s3 - 3 * s2 + 1) * t[i] + (s3 - 2 * s2 + s) * h / om_deg_s[i]
             + (-2 * s3 + 3 * s2) * t[i + 1] + (s3 - s2) * h / om_deg_s[i + 1]) - ts
        df = ((6 * s2 - 6 * s) * t[i] + (3 * s2 - 4 * s + 1) * h / om_deg_s[i]
              + (-6 * s2 + 6 * s) * t[i + 1] + (3 * s2 - 2 * s) * h / om_deg_s[i + 1])
        s = s - f / df
    return theta[i] + s * h, h / df


def ramp_kinematics(rpm0: float, rpm1: float, duration_s: float, *,
                    theta0_deg: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Closed-form kinematics of a linear speed ramp on a 1 deg grid.

    Returns ``(theta_deg, t_s, omega_rad_s)``: ``omega(t) = w0 + a t``, the angle its integral.
    """
    w0, w1 = rpm0 * 6.0, rpm1 * 6.0  # deg/s
    a = (w1 - w0) / duration_s
    end = theta0_deg + w0 * duration_s + 0.5 * a * duration_s**2
    theta = theta0_deg + np.arange(0.0, end - theta0_deg + 1.0)
    d = theta - theta0_deg
    t = 2 * d / (w0 + np.sqrt(w0 * w0 + 2 * a * d)) if a else d / w0
    return theta, t, np.radians(w0 + a * t)


def pickup_from_truth(truth_blocks: Iterable[TruthKinematics], cfg: PickupConfig,
                      sample_rate_hz: float) -> PickupSignal:
    """:func:`pickup_signal` on the truth kinematics blocks of a test bed run."""
    blocks = [b for b in truth_blocks if isinstance(b, TruthKinematics)]
    if not blocks:
        raise ValueError("pickup_from_truth needs TruthKinematics blocks (SimTestBed.blocks())")
    theta = np.concatenate([b.theta0_deg + b.step_deg * np.arange(len(b)) for b in blocks])
    t = np.concatenate([b.t_s for b in blocks])
    om = np.concatenate([b.omega_rad_s for b in blocks])
    return pickup_signal(theta, t, om, cfg, sample_rate_hz)


def _tooth_layout(cfg: PickupConfig, k: np.ndarray, gap_ratio: np.ndarray,
                  rev0: int) -> tuple[np.ndarray, np.ndarray]:
    """Angle offset (in pitches) and height of the teeth ``k`` (0 where missing)."""
    wheel = cfg.wheel
    iv = wheel.intervals.astype(np.float64)
    pos = np.mod(k, cfg.teeth)
    rev = np.floor_divide(k, cfg.teeth) - rev0
    carries = np.zeros(cfg.teeth, bool)
    carries[list(wheel.present)] = True
    height = np.where(carries[pos], 1.0, 0.0)
    beside = pos == wheel.present[-1]
    height = np.where(beside, cfg.attenuation, height)
    r = gap_ratio[np.clip(rev, 0, gap_ratio.size - 1)]
    # the last tooth before the reference gap moved towards it by a pitches:
    # (iv0 + a) / (iv_last - a) = r (on a one-gap wheel (m + 1 + a) / (1 - a) = r)
    num = (r - cfg.missing - 1.0) if wheel.single_gap else (r * iv[-1] - iv[0])
    shift = np.where(beside, num / (r + 1.0), 0.0)
    return shift, height


def pickup_signal(theta_deg: np.ndarray, t_s: np.ndarray, omega_rad_s: np.ndarray, cfg: PickupConfig,
                  sample_rate_hz: float) -> PickupSignal:
    """The sampled pickup voltage over the span of the kinematics.

    Parameters
    ----------
    theta_deg, t_s, omega_rad_s : ndarray (n,)
        Crank angle grid (increasing), its times (s) and speeds (rad/s).
    cfg : PickupConfig
    sample_rate_hz : float
        ADC rate; samples start at the first whole sample inside the grid.

    Returns
    -------
    PickupSignal
    """
    theta = np.asarray(theta_deg, np.float64)
    t = np.asarray(t_s, np.float64)
    om = np.degrees(np.asarray(omega_rad_s, np.float64))
    fs = float(sample_rate_hz)
    pitch = 360.0 / cfg.teeth
    sig = cfg.width * pitch
    rng = np.random.default_rng(cfg.seed)
    # revolutions (by wheel count) touched, and their gap ratios
    k_lo = math.floor((theta[0] - cfg.first_tooth_deg) / pitch) - 2
    k_hi = math.ceil((theta[-1] - cfg.first_tooth_deg) / pitch) + 2
    rev0 = math.floor(k_lo / cfg.teeth)
    n_revs = math.floor(k_hi / cfg.teeth) - rev0 + 1
    gap_lo, gap_hi = cfg.gap_ratio_range
    gap_ratio = rng.uniform(gap_lo, gap_hi, n_revs)
    j0, j1 = math.ceil(t[0] * fs), math.floor(t[-1] * fs)
    ts = np.arange(j0, j1 + 1) / fs
    ang, w = _angle_at(theta, t, om, ts)
    kc = np.round((ang - cfg.first_tooth_deg) / pitch).astype(np.int64)
    h = np.zeros(ts.size)
    dh = np.zeros(ts.size)  # dh/dtheta, per deg
    for dk in (-2, -1, 0, 1, 2):
        k = kc + dk
        shift, height = _tooth_layout(cfg, k, gap_ratio, rev0)
        centre = cfg.first_tooth_deg + pitch * (k - shift)
        split = cfg.split & (height > 0.0) & (height < 1.0)
        for off in ((-0.25, 0.25) if cfg.split else (0.0,)):
            w_deg = np.where(split, 0.5 * sig, sig)  # the split tooth: two narrow humps
            u = ang - (centre + off * pitch * split)
            g = height * np.exp(-0.5 * (u / w_deg) ** 2)
            h += g
            dh += -u / w_deg**2 * g * (w_deg / sig)  # humps of the same slope as a full tooth
    drift = 1.0 + cfg.drift_rel * np.sin(2 * np.pi * ts / cfg.drift_period_s)
    if cfg.kind == "inductive":
        # full tooth peaks at +-amplitude_v at reference_rpm: max |dh/dtheta| = 1 / (s sqrt(e))
        scale = cfg.amplitude_v * sig * math.sqrt(math.e) / (cfg.reference_rpm * 6.0)
        v = scale * w * dh
    else:
        v = cfg.amplitude_v * h
    v = cfg.offset_v + drift * v + rng.normal(0.0, cfg.noise_v, ts.size)
    # truth: tooth centres inside the record
    k = np.arange(math.ceil((theta[0] - cfg.first_tooth_deg) / pitch),
                  math.floor((theta[-1] - cfg.first_tooth_deg) / pitch) + 1)
    number = np.full(cfg.teeth, -1, np.int64)
    number[list(cfg.wheel.present)] = np.arange(cfg.wheel.n_teeth)
    k = k[number[np.mod(k, cfg.teeth)] >= 0]
    shift, _ = _tooth_layout(cfg, k, gap_ratio, rev0)
    deg = cfg.first_tooth_deg + pitch * (k - shift)
    keep = (deg > theta[0]) & (deg < theta[-1])
    k, deg = k[keep], deg[keep]
    tt = _hermite_time(theta, t, om, deg)
    keep = (tt > ts[0]) & (tt < ts[-1])
    return PickupSignal(volts=v, sample_rate_hz=fs, t0_s=float(ts[0]), tooth_t_s=tt[keep],
                        tooth_deg=deg[keep], position=number[np.mod(k[keep], cfg.teeth)],
                        gap_ratio=gap_ratio)


def adc_codes(volts: ArrayLike, range_v: float = 10.0) -> tuple[np.ndarray, float]:
    """int16 codes of a +-``range_v`` 16-bit ADC and its volts per code (clipped at full scale)."""
    step = range_v / 32768.0
    return np.clip(np.round(np.asarray(volts) / step), -32768, 32767).astype(np.int16), step
