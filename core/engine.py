"""Engine geometry: the exact slider-crank relations, vectorised in numpy.

Shared by the simulator (cylinder volume, gas torque, reciprocating inertia), by
processing (synthesised crank acceleration, method section 5) and by the model
(physical inverse). Angles follow :mod:`crankpress.conventions`: a *cylinder-local*
angle ``theta_local_deg`` is 0 at that cylinder's TDC (firing or gas exchange; the
kinematics repeat every 360 deg).

Slider-crank with crank radius ``r = stroke / 2``, con-rod ``l`` and ``lam = r / l``::

    x(theta)      = r (1 - cos theta) + l (1 - sqrt(1 - lam^2 sin^2 theta))
    dx/dtheta     = r sin theta (1 + lam cos theta / sqrt(1 - lam^2 sin^2 theta))
    V(theta)      = V_c + A x(theta),   A = pi bore^2 / 4,  V_c = V_s / (CR - 1)

``x`` is the piston displacement from TDC (m); derivatives are per radian of crank.

:class:`EngineDescription` is what a user says about an engine (docs/engine.md): the
geometry above plus the TDC offset (sign convention in
:data:`crankpress.conventions.TDC_OFFSET_CONVENTION`), the encoder, pegging, sensors and
operating point. :func:`load_engine` reads it from a TOML file,
:meth:`EngineDescription.to_toml` writes one, :meth:`EngineDescription.from_metadata` /
:meth:`EngineDescription.to_metadata` convert the ``engine`` section of a recording's
metadata, and :func:`resolve_engine` picks the one to use (a file > the recording > the
built-in defaults).
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from crankpress.conventions import CYCLE_DEG, FIRING_TDC_DEG, PA_PER_BAR

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

__all__ = ["EngineGeometry", "EngineDescription", "EngineFileError", "load_engine", "resolve_engine",
           "firing_order_to_tdc_deg", "DEFAULT_ORIGIN"]


@dataclass(frozen=True)
class EngineGeometry:
    """Geometry of an in-line reciprocating engine.

    Parameters
    ----------
    bore_m : float
        Cylinder bore, m.
    stroke_m : float
        Piston stroke, m (crank radius is half of it).
    conrod_m : float
        Con-rod length between pin centres, m.
    compression_ratio : float
        Geometric compression ratio ``(V_s + V_c) / V_c``.
    n_cylinders : int
        Number of cylinders.
    firing_tdc_deg : tuple of float
        Firing TDC of each cylinder within the 720 deg cycle, deg.
    """

    bore_m: float = 0.079
    stroke_m: float = 0.0765
    conrod_m: float = 0.135
    compression_ratio: float = 10.0
    n_cylinders: int = 3
    firing_tdc_deg: tuple = FIRING_TDC_DEG

    def __post_init__(self):
        if len(self.firing_tdc_deg) != self.n_cylinders:
            raise ValueError(
                f"firing_tdc_deg has {len(self.firing_tdc_deg)} entries, "
                f"n_cylinders is {self.n_cylinders}"
            )
        if not self.compression_ratio > 1.0:
            raise ValueError("compression_ratio must be > 1")
        if not 0.0 < self.stroke_m / 2.0 < self.conrod_m:
            raise ValueError("need 0 < crank radius < con-rod length")

    # ---- scalars -------------------------------------------------------------------
    @property
    def crank_radius_m(self) -> float:
        """Crank radius ``r = stroke / 2``, m."""
        return 0.5 * self.stroke_m

    @property
    def lambda_ratio(self) -> float:
        """Crank radius over con-rod length, ``r / l`` (dimensionless)."""
        return self.crank_radius_m / self.conrod_m

    @property
    def piston_area_m2(self) -> float:
        """Piston crown area ``pi bore^2 / 4``, m^2."""
        return 0.25 * math.pi * self.bore_m**2

    @property
    def swept_volume_m3(self) -> float:
        """Swept volume of one cylinder, m^3."""
        return self.piston_area_m2 * self.stroke_m

    @property
    def displacement_m3(self) -> float:
        """Total swept volume of all cylinders, m^3 (1.125e-3 for the default engine)."""
        return self.swept_volume_m3 * self.n_cylinders

    @property
    def clearance_volume_m3(self) -> float:
        """Clearance volume of one cylinder ``V_s / (CR - 1)``, m^3."""
        return self.swept_volume_m3 / (self.compression_ratio - 1.0)

    # ---- kinematics (vectorised) ---------------------------------------------------
    def piston_position_m(self, theta_local_deg) -> np.ndarray:
        """Piston displacement from TDC ``x(theta)``, m."""
        th = np.radians(np.asarray(theta_local_deg, dtype=np.float64))
        r, l, lam = self.crank_radius_m, self.conrod_m, self.lambda_ratio
        s = np.sin(th)
        return r * (1.0 - np.cos(th)) + l * (1.0 - np.sqrt(1.0 - (lam * s) ** 2))

    def dx_dtheta_m_per_rad(self, theta_local_deg) -> np.ndarray:
        """Piston displacement derivative ``dx/dtheta``, m per rad of crank."""
        th = np.radians(np.asarray(theta_local_deg, dtype=np.float64))
        r, lam = self.crank_radius_m, self.lambda_ratio
        s, c = np.sin(th), np.cos(th)
        return r * s * (1.0 + lam * c / np.sqrt(1.0 - (lam * s) ** 2))

    def d2x_dtheta2_m_per_rad2(self, theta_local_deg) -> np.ndarray:
        """Second derivative ``d2x/dtheta2``, m per rad^2 (for ``dJ/dtheta``)."""
        th = np.radians(np.asarray(theta_local_deg, dtype=np.float64))
        r, lam = self.crank_radius_m, self.lambda_ratio
        s, c = np.sin(th), np.cos(th)
        q = np.sqrt(1.0 - (lam * s) ** 2)
        u = s * c
        return r * c + r * lam * (np.cos(2.0 * th) / q + lam**2 * u**2 / q**3)

    def cylinder_volume_m3(self, theta_local_deg) -> np.ndarray:
        """Cylinder volume ``V(theta) = V_c + A x(theta)``, m^3."""
        return self.clearance_volume_m3 + self.piston_area_m2 * self.piston_position_m(
            theta_local_deg
        )

    def dvolume_dtheta_m3_per_rad(self, theta_local_deg) -> np.ndarray:
        """Volume derivative ``dV/dtheta = A dx/dtheta``, m^3 per rad."""
        return self.piston_area_m2 * self.dx_dtheta_m_per_rad(theta_local_deg)

    def gas_torque_nm(self, p_bar_minus_crankcase, theta_local_deg) -> np.ndarray:
        """Crank torque of one cylinder's gas force, N m.

        Parameters
        ----------
        p_bar_minus_crankcase : array_like
            Cylinder pressure minus crankcase pressure, bar.
        theta_local_deg : array_like
            Cylinder-local crank angle, deg (broadcast against the pressure).

        Returns
        -------
        ndarray
            ``F dx/dtheta`` with ``F = p A``; positive drives the crank.
        """
        force_n = np.asarray(p_bar_minus_crankcase, dtype=np.float64) * (
            PA_PER_BAR * self.piston_area_m2
        )
        return force_n * self.dx_dtheta_m_per_rad(theta_local_deg)

    def reciprocating_inertia_kg_m2(self, theta_deg, mass_kg: float) -> np.ndarray:
        """Equivalent inertia of the reciprocating masses of all cylinders, kg m^2.

        ``sum_c m (dx_c/dtheta)^2`` at crank angle ``theta_deg`` (convention frame).
        """
        th = np.asarray(theta_deg, dtype=np.float64)
        total = np.zeros_like(th)
        for tdc in self.firing_tdc_deg:
            total = total + mass_kg * self.dx_dtheta_m_per_rad(th - tdc) ** 2
        return total

    def to_dict(self) -> dict:
        """JSON-able description (for recording metadata)."""
        return {
            "bore_m": self.bore_m,
            "stroke_m": self.stroke_m,
            "conrod_m": self.conrod_m,
            "compression_ratio": self.compression_ratio,
            "n_cylinders": self.n_cylinders,
            "firing_tdc_deg": list(self.firing_tdc_deg),
            "displacement_m3": self.displacement_m3,
        }


# ---- the engine description -----------------------------------------------------------------

#: ``EngineDescription.origin`` of the built-in defaults (no description anywhere).
DEFAULT_ORIGIN = "built-in defaults (no engine description)"
#: Largest per-cylinder TDC correction, deg (larger angles belong in ``firing_tdc_deg``).
MAX_CYLINDER_TDC_OFFSET_DEG = 30.0
#: Values of ``[pegging] method``.
PEGGING_METHODS = ("auto", "manifold", "polytropic", "fixed")

_MM_PER_M = 1000.0
_TABLES = ("engine", "encoder", "pegging", "sensors", "operating_point")
_ENGINE_KEYS = ("name", "bore_mm", "stroke_mm", "conrod_mm", "compression_ratio", "cylinders", "firing_order",
                "firing_tdc_deg", "tdc_offset_deg", "cylinder_tdc_offset_deg", "crankcase_pressure_bar")
_ENCODER_KEYS = ("ppr", "teeth", "missing")
_PEGGING_KEYS = ("method", "intake_bdc_bar")
_SENSOR_KEYS = ("sensor", "unit", "unit_per_volt", "unit_offset")
_OPERATING_KEYS = ("speed_rpm", "load_nm", "mode")
#: Keys of the ``engine`` section of recording metadata that :meth:`EngineDescription.from_metadata` reads.
METADATA_KEYS = ("bore_m", "stroke_m", "conrod_m", "compression_ratio", "n_cylinders", "firing_tdc_deg",
                 "crankcase_pressure_bar", "tdc_offset_deg", "cylinder_tdc_offset_deg", "name")


class EngineFileError(ValueError):
    """An engine description (file, mapping table or metadata) is invalid; the message names
    the file, the table and the key and says what is valid."""


def firing_order_to_tdc_deg(firing_order) -> tuple:
    """Firing TDC of each cylinder (cylinder 1 first), deg, from a firing order.

    The cylinder at position ``i`` of the firing order fires at ``720 i / n`` deg; the
    order must start with cylinder 1 (0 deg = its firing TDC).

    Examples
    --------
    >>> firing_order_to_tdc_deg([1, 3, 4, 2])
    (0.0, 540.0, 180.0, 360.0)
    """
    order = [int(c) for c in firing_order]
    n = len(order)
    if sorted(order) != list(range(1, n + 1)):
        raise ValueError(f"firing_order {order} must name every cylinder 1..{n} once")
    if order[0] != 1:
        raise ValueError(f"firing_order {order} must start with cylinder 1 (0 deg is its firing TDC)")
    tdc = [0.0] * n
    for i, c in enumerate(order):
        tdc[c - 1] = CYCLE_DEG * i / n
    return tuple(tdc)


def _number(where: str, key: str, value, *, lo=None, hi=None, lo_open=True, hi_open=True, integer=False):
    ok_type = isinstance(value, int) if integer else isinstance(value, (int, float))
    if isinstance(value, bool) or not ok_type or not math.isfinite(value):
        kind = "a whole number" if integer else "a number"
        raise EngineFileError(f"{where}: {key} = {value!r} must be {kind}")
    bad_lo = lo is not None and (value <= lo if lo_open else value < lo)
    bad_hi = hi is not None and (value >= hi if hi_open else value > hi)
    if bad_lo or bad_hi:
        rng = (f"{'(' if lo_open else '['}{'-inf' if lo is None else lo}, "
               f"{'inf' if hi is None else hi}{')' if hi_open else ']'}")
        raise EngineFileError(f"{where}: {key} = {value!r} must lie in {rng}")
    return int(value) if integer else float(value)


def _table(where: str, data, allowed) -> dict:
    if not isinstance(data, dict):
        raise EngineFileError(f"{where} must be a table")
    unknown = sorted(set(data) - set(allowed))
    if unknown:
        raise EngineFileError(f"{where}: unknown key(s) {', '.join(unknown)}; valid: {', '.join(allowed)}")
    return data


def _number_list(where: str, key: str, value, n: int) -> list:
    if not isinstance(value, (list, tuple)) or len(value) != n:
        raise EngineFileError(f"{where}: {key} = {value!r} must be a list of {n} numbers (one per cylinder)")
    return [_number(where, f"{key}[{i}]", v) for i, v in enumerate(value)]


@dataclass(frozen=True)
class EngineDescription:
    """What a user says about an engine (docs/engine.md).

    Parameters
    ----------
    geometry : EngineGeometry
        Bore, stroke, con-rod, compression ratio, cylinders and their nominal firing TDCs.
    tdc_offset_deg : float
        The 1 ppr index edge (encoder) or the reference tooth (wheel) lies this many crank
        deg after the firing TDC of cylinder 1 (:data:`crankpress.conventions.TDC_OFFSET_CONVENTION`).
    cylinder_tdc_offset_deg : tuple of float
        Per-cylinder correction of its firing TDC, deg: cylinder ``c`` fires at
        ``firing_tdc_deg[c] + cylinder_tdc_offset_deg[c]`` (zeros when not given).
    crankcase_pressure_bar : float
        Crankcase pressure, bar absolute.
    encoder : dict
        ``{"ppr": N}`` or ``{"teeth": N, "missing": M}``.
    pegging : dict
        ``{"method": ..., "intake_bdc_bar": ...}`` as given (kept for the pressure stage).
    sensors : dict
        Per channel: ``{"sensor": ..., "unit": ..., "unit_per_volt": ..., "unit_offset": ...}``.
    operating_point : dict
        ``speed_rpm``, ``load_nm``, ``mode`` when the recording does not know them.
    name : str
    origin : str
        Where the description came from (a file, a mapping, a recording, the defaults).
    """

    geometry: EngineGeometry = field(default_factory=EngineGeometry)
    tdc_offset_deg: float = 0.0
    cylinder_tdc_offset_deg: tuple | None = None
    crankcase_pressure_bar: float = 1.0
    encoder: dict = field(default_factory=lambda: {"ppr": 360})
    pegging: dict = field(default_factory=lambda: {"method": "auto"})
    sensors: dict = field(default_factory=dict)
    operating_point: dict = field(default_factory=dict)
    name: str = "default"
    origin: str = DEFAULT_ORIGIN

    def __post_init__(self):
        n = self.geometry.n_cylinders
        corr = self.cylinder_tdc_offset_deg
        corr = (0.0,) * n if corr is None else tuple(float(v) for v in corr)
        if len(corr) != n:
            raise EngineFileError(f"{self.origin}: cylinder_tdc_offset_deg has {len(corr)} entries, "
                                  f"the engine has {n} cylinders")
        object.__setattr__(self, "cylinder_tdc_offset_deg", corr)

    # ---- derived -------------------------------------------------------------------------
    @property
    def is_default(self) -> bool:
        """True for the built-in defaults (nothing described the engine)."""
        return self.origin == DEFAULT_ORIGIN

    @property
    def index_angle_deg(self) -> float:
        """Where the index edge lies in the convention frame, deg: ``tdc_offset_deg`` minus the
        correction of cylinder 1 (0 deg is the corrected firing TDC of cylinder 1)."""
        return float(self.tdc_offset_deg - self.cylinder_tdc_offset_deg[0])

    def corrected_geometry(self) -> EngineGeometry:
        """The geometry with every firing TDC corrected (``firing_tdc_deg[c] +
        cylinder_tdc_offset_deg[c]``), relative to the corrected firing TDC of cylinder 1."""
        c0 = self.cylinder_tdc_offset_deg[0]
        tdc = tuple(float(t + c - c0) for t, c in zip(self.geometry.firing_tdc_deg, self.cylinder_tdc_offset_deg))
        return EngineGeometry(self.geometry.bore_m, self.geometry.stroke_m, self.geometry.conrod_m,
                              self.geometry.compression_ratio, self.geometry.n_cylinders, tdc)

    def summary(self) -> str:
        """One line: ``79.0 x 76.5 mm, conrod 135.0 mm, 3 cylinders, CR 10, TDC offset 0 deg``."""
        g = self.geometry
        return (f"{g.bore_m * _MM_PER_M:.1f} x {g.stroke_m * _MM_PER_M:.1f} mm, "
                f"conrod {g.conrod_m * _MM_PER_M:.1f} mm, {g.n_cylinders} cylinders, "
                f"CR {g.compression_ratio:g}, TDC offset {self.tdc_offset_deg:g} deg")

    # ---- metadata ------------------------------------------------------------------------
    def to_metadata(self) -> dict:
        """The ``engine`` section of recording metadata (SI units, deg)."""
        md = self.geometry.to_dict()
        md.update(crankcase_pressure_bar=self.crankcase_pressure_bar, tdc_offset_deg=self.tdc_offset_deg,
                  cylinder_tdc_offset_deg=list(self.cylinder_tdc_offset_deg), name=self.name)
        return md

    @classmethod
    def from_metadata(cls, engine: dict, origin: str = "the recording's metadata") -> EngineDescription:
        """From the ``engine`` section of recording metadata; missing keys take the defaults
        (``tdc_offset_deg`` 0), others (e.g. ``displacement_m3``) are ignored."""
        where = f"{origin}: engine"
        if not isinstance(engine, dict):
            raise EngineFileError(f"{where} must be a table, got {type(engine).__name__}")
        d = EngineGeometry()
        n = _number(where, "n_cylinders", engine.get("n_cylinders", d.n_cylinders), lo=1, hi=24,
                    lo_open=False, hi_open=False, integer=True)
        tdc = engine.get("firing_tdc_deg", d.firing_tdc_deg if n == d.n_cylinders else None)
        if tdc is None:
            tdc = tuple(CYCLE_DEG * i / n for i in range(n))
        tdc = tuple(_number_list(where, "firing_tdc_deg", tdc, n))
        try:
            geo = EngineGeometry(*(_number(where, k, engine.get(k, getattr(d, k)), lo=0.0)
                                   for k in ("bore_m", "stroke_m", "conrod_m", "compression_ratio")), n, tdc)
        except ValueError as exc:
            raise EngineFileError(f"{where}: {exc}") from None
        corr = engine.get("cylinder_tdc_offset_deg")
        return cls(geo, _number(where, "tdc_offset_deg", engine.get("tdc_offset_deg", 0.0), lo=-360.0, hi=360.0),
                   None if corr is None else tuple(_number_list(where, "cylinder_tdc_offset_deg", corr, n)),
                   _number(where, "crankcase_pressure_bar", engine.get("crankcase_pressure_bar", 1.0), lo=0.0),
                   name=str(engine.get("name", "default")), origin=origin)

    # ---- files ---------------------------------------------------------------------------
    @classmethod
    def from_tables(cls, data: dict, origin: str) -> EngineDescription:
        """From the tables of an engine file or an import mapping (``engine``, ``encoder``,
        ``pegging``, ``sensors``, ``operating_point``; each optional). ``origin`` names the
        file in every error."""
        unknown = sorted(set(data) - set(_TABLES))
        if unknown:
            raise EngineFileError(f"{origin}: unknown table(s) {', '.join(unknown)}; valid: {', '.join(_TABLES)}")
        d = EngineGeometry()
        eng = _table(f"{origin}: [engine]", data.get("engine", {}), _ENGINE_KEYS)
        w = f"{origin}: [engine]"
        mm = {k: _number(w, k, eng.get(k, getattr(d, k[:-3] + "_m") * _MM_PER_M), lo=0.0)
              for k in ("bore_mm", "stroke_mm", "conrod_mm")}
        cr = _number(w, "compression_ratio", eng.get("compression_ratio", d.compression_ratio), lo=1.0)
        n = _number(w, "cylinders", eng.get("cylinders", d.n_cylinders), lo=1, hi=24, lo_open=False,
                    hi_open=False, integer=True)
        tdc = None
        if "firing_order" in eng:
            order = eng["firing_order"]
            if not isinstance(order, list) or len(order) != n or not all(
                    isinstance(c, int) and not isinstance(c, bool) for c in order):
                raise EngineFileError(f"{w}: firing_order = {order!r} must list the {n} cylinder numbers "
                                      f"1..{n} in firing order, e.g. {list(range(1, n + 1))}")
            try:
                tdc = firing_order_to_tdc_deg(order)
            except ValueError as exc:
                raise EngineFileError(f"{w}: {exc}") from None
        if "firing_tdc_deg" in eng:
            given = tuple(_number_list(w, "firing_tdc_deg", eng["firing_tdc_deg"], n))
            if given[0] != 0.0 or not all(0.0 <= t < CYCLE_DEG for t in given) or len(set(given)) != n:
                raise EngineFileError(f"{w}: firing_tdc_deg = {list(given)} must start with 0 (cylinder 1) and "
                                      f"hold {n} different angles in [0, 720) deg")
            if tdc is not None and not np.allclose(given, tdc, rtol=0.0, atol=1e-9):
                raise EngineFileError(f"{w}: firing_order {eng['firing_order']} gives firing_tdc_deg "
                                      f"{list(tdc)}, but firing_tdc_deg = {list(given)}; give one of the two")
            tdc = given
        if tdc is None:
            tdc = d.firing_tdc_deg if n == d.n_cylinders else tuple(CYCLE_DEG * i / n for i in range(n))
        if not 0.0 < mm["stroke_mm"] / 2.0 < mm["conrod_mm"]:
            raise EngineFileError(f"{w}: conrod_mm = {mm['conrod_mm']} must be longer than half the stroke "
                                  f"(stroke_mm / 2 = {mm['stroke_mm'] / 2})")
        geo = EngineGeometry(mm["bore_mm"] / _MM_PER_M, mm["stroke_mm"] / _MM_PER_M, mm["conrod_mm"] / _MM_PER_M,
                             cr, n, tuple(float(t) for t in tdc))
        offset = _number(w, "tdc_offset_deg", eng.get("tdc_offset_deg", 0.0), lo=-360.0, hi=360.0)
        corr = None
        if "cylinder_tdc_offset_deg" in eng:
            corr = tuple(_number_list(w, "cylinder_tdc_offset_deg", eng["cylinder_tdc_offset_deg"], n))
            m = MAX_CYLINDER_TDC_OFFSET_DEG
            for i, v in enumerate(corr):
                _number(w, f"cylinder_tdc_offset_deg[{i}]", v, lo=-m, hi=m, lo_open=False, hi_open=False)
        crankcase = _number(w, "crankcase_pressure_bar", eng.get("crankcase_pressure_bar", 1.0), lo=0.0)
        name = eng.get("name", "default")
        if not isinstance(name, str):
            raise EngineFileError(f"{w}: name = {name!r} must be a string")
        encoder = _encoder(f"{origin}: [encoder]", data.get("encoder", {"ppr": 360}))
        pegging = _pegging(f"{origin}: [pegging]", data.get("pegging", {"method": "auto"}))
        sensors = _sensors(f"{origin}: [sensors]", data.get("sensors", {}))
        op = _operating_point(f"{origin}: [operating_point]", data.get("operating_point", {}))
        return cls(geo, offset, corr, crankcase, encoder, pegging, sensors, op, name, origin)

    def to_toml(self) -> str:
        """The description as a commented TOML file (what ``crankpress engine-config`` writes)."""
        g = self.geometry
        tdc = ", ".join(repr(float(t)) for t in g.firing_tdc_deg)
        corr = ", ".join(repr(float(t)) for t in self.cylinder_tdc_offset_deg)
        lines = [
            "# crankpress engine description (docs/engine.md). Lengths in mm, angles in crank deg.",
            "[engine]",
            f"name = {_toml_str(self.name)}",
            f"bore_mm = {_mm(g.bore_m)}",
            f"stroke_mm = {_mm(g.stroke_m)}",
            f"conrod_mm = {_mm(g.conrod_m)}           # between pin centres",
            f"compression_ratio = {g.compression_ratio!r}      # geometric, (V_s + V_c) / V_c",
            f"cylinders = {g.n_cylinders}",
            f"firing_tdc_deg = [{tdc}]   # or firing_order = [1, 2, 3]: position i fires at 720 i / n",
            f"tdc_offset_deg = {float(self.tdc_offset_deg)!r}               # the 1 ppr index edge (encoder) or the "
            "reference tooth (wheel)",
            "                                   # lies this many crank deg AFTER the firing TDC of cylinder 1",
            "                                   # (crankpress tdc MOTORED.mcap measures it)",
            f"cylinder_tdc_offset_deg = [{corr}]   # per cylinder: its firing TDC lies this much later",
            f"crankcase_pressure_bar = {float(self.crankcase_pressure_bar)!r}       # absolute",
            "",
            "[encoder]                          # ppr = N (1 ppr index + N ppr track), or teeth = 60 and missing = 2",
            *(f"{k} = {v}" for k, v in self.encoder.items()),
            "",
            "[pegging]                          # auto: manifold if recorded, else polytropic",
            *(f"{k} = {_toml_value(v)}" for k, v in self.pegging.items()),
            "# intake_bdc_bar = 1.0             # the pressure at intake BDC for method = \"fixed\", bar absolute",
            "",
            "# [sensors.p_cyl1]                 # optional, per channel:",
            "# sensor = \"Kistler 6125C\"",
            "# unit_per_volt = 20.0             # bar per volt of the charge amplifier",
        ]
        for ch, t in self.sensors.items():
            lines += ["", f"[sensors.{ch}]", *(f"{k} = {_toml_value(v)}" for k, v in t.items())]
        lines += ["", "[operating_point]                  # when the recording does not know it"]
        if self.operating_point:
            lines += [f"{k} = {_toml_value(v)}" for k, v in self.operating_point.items()]
        else:
            lines += ["# speed_rpm = 1200.0", "# load_nm = 15.0"]
        return "\n".join(lines) + "\n"


def _mm(length_m: float) -> str:
    """A length in m as mm for the file, exact enough to read back the same float."""
    mm = length_m * _MM_PER_M
    for digits in range(6, 18):
        text = f"{mm:.{digits}g}"
        if float(text) / _MM_PER_M == length_m:
            return text if any(ch in text for ch in ".e") else text + ".0"
    return repr(mm)


def _toml_str(s: str) -> str:
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"') + '"'


def _toml_value(v) -> str:
    if isinstance(v, str):
        return _toml_str(v)
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)
    return str(v)


def _encoder(where: str, t) -> dict:
    t = _table(where, t, _ENCODER_KEYS)
    if "ppr" in t and ("teeth" in t or "missing" in t):
        raise EngineFileError(f"{where}: give ppr (an encoder) or teeth and missing (a tooth wheel), not both")
    if "ppr" in t:
        return {"ppr": _number(where, "ppr", t["ppr"], lo=2, hi=100000, lo_open=False, integer=True)}
    if "teeth" not in t:
        raise EngineFileError(f"{where}: needs ppr = N (an encoder) or teeth = N and missing = M (a tooth wheel)")
    teeth = _number(where, "teeth", t["teeth"], lo=3, hi=1000, lo_open=False, integer=True)
    missing = _number(where, "missing", t.get("missing", 0), lo=0, hi=teeth - 2, lo_open=False,
                      hi_open=False, integer=True)
    return {"teeth": teeth, "missing": missing}


def _pegging(where: str, t) -> dict:
    t = dict(_table(where, t, _PEGGING_KEYS))
    method = t.get("method", "auto")
    if method not in PEGGING_METHODS:
        raise EngineFileError(f"{where}: method = {method!r}; valid: {', '.join(PEGGING_METHODS)}")
    t["method"] = method
    if "intake_bdc_bar" in t:
        t["intake_bdc_bar"] = _number(where, "intake_bdc_bar", t["intake_bdc_bar"], lo=0.0)
    elif method == "fixed":
        raise EngineFileError(f"{where}: method = \"fixed\" needs intake_bdc_bar (bar absolute)")
    return t


def _sensors(where: str, t) -> dict:
    t = _table(where, t, tuple(t) if isinstance(t, dict) else ())
    out = {}
    for ch, st in t.items():
        w = f"{where[:-1]}.{ch}]"
        st = dict(_table(w, st, _SENSOR_KEYS))
        for k in ("sensor", "unit"):
            if k in st and not isinstance(st[k], str):
                raise EngineFileError(f"{w}: {k} = {st[k]!r} must be a string")
        for k in ("unit_per_volt", "unit_offset"):
            if k in st:
                st[k] = _number(w, k, st[k])
        out[ch] = st
    return out


def _operating_point(where: str, t) -> dict:
    t = dict(_table(where, t, _OPERATING_KEYS))
    if "speed_rpm" in t:
        t["speed_rpm"] = _number(where, "speed_rpm", t["speed_rpm"], lo=0.0)
    if "load_nm" in t:
        t["load_nm"] = _number(where, "load_nm", t["load_nm"])
    if "mode" in t and not isinstance(t["mode"], str):
        raise EngineFileError(f"{where}: mode = {t['mode']!r} must be a string, e.g. \"test_point\"")
    return t


def load_engine(path) -> EngineDescription:
    """Read and validate an engine description (TOML, docs/engine.md).

    Raises
    ------
    EngineFileError
        Unreadable or not TOML, an unknown table or key, or a value out of range; the
        message names the file, table and key and says what is valid.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise EngineFileError(f"engine description {path}: {exc}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise EngineFileError(f"engine description {path}: not valid TOML: {exc}") from None
    return EngineDescription.from_tables(data, str(path))


def resolve_engine(metadata: dict, override: EngineDescription | None = None) -> tuple[EngineDescription, str]:
    """The engine description to use for a recording, and a provenance note saying where it came from.

    Precedence: ``override`` (an ``--engine`` file) > the recording's ``engine`` metadata
    section > the built-in defaults. A derived recording whose provenance says it used the
    defaults counts as having no description (``is_default``).
    """
    md = metadata or {}
    prov = md.get("provenance", {}) if isinstance(md.get("provenance"), dict) else {}
    prior = prov.get("engine")
    recorded = "engine" in md and not (isinstance(prior, str) and prior.startswith(DEFAULT_ORIGIN))
    if override is not None:
        where = f"--engine {Path(override.origin).name}"
        return override, where + (" (overrides the recording's metadata)" if recorded else "")
    if recorded:
        note = prior if isinstance(prior, str) else "the recording's metadata"
        return EngineDescription.from_metadata(md["engine"], origin=note), note
    desc = EngineDescription()
    if "engine" in md:  # a derived file processed with the defaults: the same defaults
        desc = EngineDescription.from_metadata(md["engine"], origin=DEFAULT_ORIGIN)
    return desc, DEFAULT_ORIGIN


def default_engine_warning(desc: EngineDescription) -> str:
    """The warning when no engine description is known: the defaults used and how to give one."""
    return (f"warning: no engine description: using the built-in {desc.summary()}; "
            "pass --engine ENGINE.toml (crankpress engine-config writes one)")
