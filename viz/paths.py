"""Rerun entity paths and timelines: the data's own names, with units (docs/viewer.md).

One place for every path, so the loggers, the blueprint, the tests and the docs agree.
"""

from __future__ import annotations

# -- timelines ----------------------------------------------------------------------
#: Seconds since the recording's start trigger (a duration timeline).
TIME = "time"
#: Crank angle in whole degrees, convention frame (0 = firing TDC of cylinder 1),
#: counted on from cycle to cycle (cycle k spans about 720 k .. 720 (k + 1)).
CRANK_ANGLE = "crank_angle"
#: Engine cycle number (sequence).
CYCLE = "cycle"
#: Training epoch (sequence).
EPOCH = "epoch"

# -- raw topics (as acquired) -------------------------------------------------------
RAW_ENCODER = "/raw/encoder"
RAW_TEETH = "/raw/teeth"
RAW_ADC = "/raw/adc"
SETPOINT = "/testbed/setpoint"
EVENTS = "/events"


def raw_encoder_period(channel: str) -> str:
    """``/raw/encoder/<channel>/period_ticks``: counter ticks between consecutive edges."""
    return f"{RAW_ENCODER}/{channel}/period_ticks"


def raw_tooth_period(wheel: str) -> str:
    """``/raw/teeth/<wheel>/period_ticks``: timer ticks between consecutive teeth of a crank wheel (the
    gap's period is the longer one), on the ``time`` timeline."""
    return f"{RAW_TEETH}/{wheel}/period_ticks"


def raw_adc(name: str, unit: str) -> str:
    """``/raw/adc/<name>_<unit>``: an ADC channel in its own unit (piezo: unpegged)."""
    return f"{RAW_ADC}/{name}_{unit}" if unit else f"{RAW_ADC}/{name}"


# -- derived topics (processing) ----------------------------------------------------
KINEMATICS = "/kinematics"
KIN_OMEGA = "/kinematics/omega_rad_s"
KIN_ALPHA = "/kinematics/alpha_rad_s2"
KIN_OMEGA_RAW = "/kinematics/omega_raw_rad_s"
KIN_ALPHA_RAW = "/kinematics/alpha_raw_rad_s2"
PRESSURE = "/pressure"
PRESSURE_MERGED = "/pressure/merged_bar"
CYCLES = "/cycles"
#: CycleMetrics fields logged per cylinder and cycle.
CYCLE_FIELDS = ("pmax_bar", "theta_pmax_deg", "imep_net_bar", "imep_gross_bar", "pmep_bar",
                "mfb10_deg", "mfb50_deg", "mfb90_deg")
#: The per-cycle figures logged in compact mode (beside processing).
CYCLE_FIELDS_COMPACT = ("pmax_bar", "theta_pmax_deg", "imep_net_bar", "mfb50_deg")


def cylinder_pressure(cylinder: int) -> str:
    """``/pressure/cyl<k>_bar``: pegged absolute pressure of cylinder k (1-based)."""
    return f"{PRESSURE}/cyl{cylinder}_bar"


def cycle_metric(cylinder: int, field: str, root: str = CYCLES) -> str:
    """``/cycles/cyl<k>/<field>``, e.g. ``/cycles/cyl1/pmax_bar``."""
    return f"{root}/cyl{cylinder}/{field}"


# -- combustion views (viz/log_combustion.py) -----------------------------------------
COMBUSTION = "/combustion"
#: p-V loops, one line strip per cylinder and cycle: ``(log10 V / cm³, log10 p / bar)``.
COMBUSTION_PV = "/combustion/pv"
#: Per-cycle scatter points: ``(theta_pmax_deg, pmax_bar)`` and ``(mfb50_deg, imep_net_bar)``.
COMBUSTION_PMAX = "/combustion/pmax_scatter"
COMBUSTION_IMEP = "/combustion/imep_scatter"
HEAT_RELEASE = "/combustion/heat_release"
HEAT_RATE = "/combustion/heat_rate"
PRESSURE_RISE = "/combustion/dp_dtheta"


def heat_release(cylinder: int) -> str:
    """``/combustion/heat_release/cyl<k>_j``: cumulative net apparent heat release, J."""
    return f"{HEAT_RELEASE}/cyl{cylinder}_j"


def heat_rate(cylinder: int) -> str:
    """``/combustion/heat_rate/cyl<k>_j_deg``: its rate dQ/dtheta, J/deg."""
    return f"{HEAT_RATE}/cyl{cylinder}_j_deg"


def pressure_rise(cylinder: int) -> str:
    """``/combustion/dp_dtheta/cyl<k>_bar_deg``: the pressure rise rate dp/dtheta, bar/deg."""
    return f"{PRESSURE_RISE}/cyl{cylinder}_bar_deg"


# -- model and training -------------------------------------------------------------
MODEL = "/model"
MODEL_TARGET = "/model/target_bar"
MODEL_PREDICTED = "/model/predicted_bar"
MODEL_ERROR = "/model/error"
MODEL_ERROR_PMAX = "/model/error/pmax_pct"
MODEL_ERROR_ANGLE = "/model/error/theta_pmax_deg"
#: Predicted CycleMetrics (``source`` other than "measured").
MODEL_CYCLES = "/model/cycles"
#: A prediction's Pmax per cycle with its 2-sigma error bar (``CycleMetrics.pmax_band_bar``).
MODEL_BAND = "/model/band"
#: The series of :data:`MODEL_BAND` per cylinder: the reconstructed Pmax and the band's edges.
BAND_LEAVES = ("pmax_bar", "pmax_hi_bar", "pmax_lo_bar")


def band_series(cylinder: int, leaf: str) -> str:
    """``/model/band/cyl<k>/<leaf>`` (a :data:`BAND_LEAVES` leaf), e.g. ``/model/band/cyl1/pmax_hi_bar``."""
    return f"{MODEL_BAND}/cyl{cylinder}/{leaf}"
TRAINING = "/training"
TRAINING_BEST = "/training/best_epoch"


def training_curve(split: str, metric: str = "mse") -> str:
    """``/training/<split>_<metric>``, e.g. ``/training/val_mse``."""
    return f"{TRAINING}/{split}_{metric}"


# -- simulator truth (opt-in) and text ----------------------------------------------
TRUTH = "/truth"
TRUTH_OMEGA = "/truth/kinematics/omega_rad_s"
TRUTH_ALPHA = "/truth/kinematics/alpha_rad_s2"
TRUTH_PRESSURE = "/truth/pressure"
TRUTH_CYCLES = "/truth/cycles"
PROVENANCE = "/provenance"
