"""A nonlinear driveline coupling (a dual-mass flywheel), identified from the recordings for the prior.

With the crank's motion measured (``omega``, ``alpha`` per sample of the angle grid, time steps
``dt = step / omega``), the twist ``z = theta_e - theta_d`` of a coupling to a dynamometer-side
inertia ``J_d`` obeys (docs/model.md *A nonlinear driveline*)::

    z'' = alpha - g(z, z') + T_load / J_d - d_g (z' - (omega - omega_bar))
    g(z, z') = w1^2 s(z) + 2 zeta w1 z' + h tanh(z' / FRICTION_RATE_RAD_S)        (T_c / J_d)

``s`` the spring's twist: 0 inside the free play ``+-lash/2``, ``|z| - lash/2`` up to the stop
(``lash/2 + stop_twist``), then ``stiffness_ratio`` times steeper, odd in ``z``; ``w1`` the first
stage's mode with the crank held; ``h`` the arc springs' friction over ``J_d``; ``d_g`` the
dynamometer side's damping to ground over ``J_d`` (its speed loop), relative to ``omega_bar``, the
crank speed low-passed over :data:`LOAD_TAU_S`. The mean twist sits where the coupling carries the
brake torque ``T_load``; a model sees only the kinematics, so ``T_load / J_d`` is a plane in the
low-passed speed and RMS acceleration fitted on the training recordings (whose brake torque, the
test point's ``load_nm``, is known). The engine's own acceleration is ``alpha + r g`` (``r = J_d /
J_e``): what :class:`~crankpress.model.baselines.LaggedInverse` regresses on (:func:`decouple`).

The state ``(z, z', omega_bar, alpha^2_bar, y)`` (``y`` the lagged damping to ground) is carried from
sample to sample and across blocks, so
a stream gives the same numbers however it is cut. :func:`identify_coupling` fits the parameters
to the training cycles' torque balance (the gas torque of every cylinder from the measured
pressures, as :func:`crankpress.model.driveline.torque_rows`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from crankpress.model._jit import njit
from crankpress.model.driveline import RESIDUAL_RATIO_MAX

if TYPE_CHECKING:
    from crankpress.process.dataset import CycleSet

__all__ = ["CouplingFit", "coupling_filter", "decouple", "identify_coupling", "spring_twist", "brake_torque_nm",
           "COUPLING_RATIO_MAX", "LOAD_TAU_S", "FRICTION_RATE_RAD_S", "SUBSTEPS"]

#: Time constant of the low-passed speed and squared acceleration the load plane reads, s. Chosen
#: (not tuned on data) to span several cycles at the slowest speed a bed runs (0.12 s a cycle at 1000 rpm).
LOAD_TAU_S = 0.5
#: Twist rate at which the friction reaches tanh(1) of its value, rad/s: a smooth sign, well below the
#: twist rates of a firing engine (several rad/s); a chosen constant.
FRICTION_RATE_RAD_S = 0.05
#: RK4 steps per sample of the angle grid (the acceleration held over the sample's step).
SUBSTEPS = 2
#: The nonlinear coupling is used when its torque residual is at most this share of the better of
#: the linear driveline's and no driveline's (the rule, :meth:`CouplingFit.explains_torque`):
#: the linear rule's value (:data:`crankpress.model.driveline.RESIDUAL_RATIO_MAX`), not tuned here.
COUPLING_RATIO_MAX = RESIDUAL_RATIO_MAX
#: The parameters' order in :meth:`CouplingFit.prior_options` (a model file's ``coupling`` list).
FIELDS = ("hz", "lash_deg", "stop_twist_deg", "stiffness_ratio", "zeta", "friction_rad_s2", "ground_per_s",
          "ground_lag_s", "inertia_ratio", "load_c0", "load_c_omega", "load_c_alpha", "load_c_omega_alpha",
          "alpha_rms_init")


@dataclass(frozen=True)
class CouplingFit:
    """A nonlinear coupling (:func:`identify_coupling`); the model's parameters, plain floats.

    Attributes
    ----------
    hz : float
        First stage's mode with the crank held, ``sqrt(k1 / J_d) / 2 pi``, Hz.
    lash_deg, stop_twist_deg, stiffness_ratio : float
        Total free play, deg; first stage's twist beyond it before the stop, deg (0: no stop);
        the stop's stiffness over the first stage's.
    zeta, friction_rad_s2, ground_per_s : float
        First stage's viscous damping ratio; friction torque over ``J_d``, rad/s^2; damping to
        ground over ``J_d``, 1/s.
    inertia_ratio : float
        ``J_d / J_e``.
    load_c0, load_c_omega, load_c_alpha, load_c_omega_alpha : float
        ``T_load / J_d`` (rad/s^2) as ``c0 + c_w w + c_a a + c_wa w a``, ``w`` the low-passed speed
        (rad/s), ``a`` the low-passed RMS acceleration (rad/s^2).
    alpha_rms_init : float
        ``a`` at the start of a record (the training cycles' RMS acceleration).
    rms_nm, rms_linear_nm, rms_without_nm : float
        Torque residual of this fit, of the linear driveline's and without a driveline, N m.
    """

    hz: float
    lash_deg: float
    stop_twist_deg: float
    stiffness_ratio: float
    zeta: float
    friction_rad_s2: float
    ground_per_s: float
    inertia_ratio: float
    ground_lag_s: float = 0.0
    load_c0: float = 0.0
    load_c_omega: float = 0.0
    load_c_alpha: float = 0.0
    load_c_omega_alpha: float = 0.0
    alpha_rms_init: float = 0.0
    rms_nm: float = float("nan")
    rms_linear_nm: float = float("nan")
    rms_without_nm: float = float("nan")

    @property
    def residual_ratio(self) -> float:
        """``rms_nm`` over the better of ``rms_linear_nm`` and ``rms_without_nm``."""
        ref = np.nanmin([self.rms_linear_nm, self.rms_without_nm])
        return float(self.rms_nm / ref) if ref > 0 else 1.0

    @property
    def explains_torque(self) -> bool:
        """The rule that switches the nonlinear coupling on: it leaves at most :data:`COUPLING_RATIO_MAX`
        of the better linear fit's torque residual, with physical values (a positive inertia ratio,
        lash and stop twist >= 0, a stop ratio >= 1, damping ratio in [0, 1))."""
        return (self.residual_ratio <= COUPLING_RATIO_MAX and self.inertia_ratio > 0.0 and self.lash_deg >= 0.0
                and self.stop_twist_deg >= 0.0 and self.stiffness_ratio >= 1.0 and 0.0 <= self.zeta < 1.0)

    def prior_options(self) -> dict[str, Any]:
        """The :class:`~crankpress.model.baselines.LaggedInverse` keyword: ``coupling``, the model's
        parameters as a list in :data:`FIELDS` order."""
        return {"coupling": tuple(float(getattr(self, k)) for k in FIELDS)}

    def to_dict(self) -> dict[str, float]:
        """Plain floats (a bundle's provenance)."""
        return {k: float(v) for k, v in asdict(self).items()}


def _params(values: Sequence[float], step_deg: float) -> np.ndarray:
    """The kernel's parameter vector of a :data:`FIELDS` list."""
    d = dict(zip(FIELDS, (float(v) for v in values), strict=True))
    w1 = 2.0 * math.pi * d["hz"]
    a = 0.5 * math.radians(d["lash_deg"])
    b = a + math.radians(d["stop_twist_deg"]) if d["stop_twist_deg"] > 0.0 else 0.0
    return np.array([math.radians(step_deg), w1, a, b, d["stiffness_ratio"], 2.0 * d["zeta"] * w1,
                     d["friction_rad_s2"], FRICTION_RATE_RAD_S, d["ground_per_s"], LOAD_TAU_S, d["load_c0"],
                     d["load_c_omega"], d["load_c_alpha"], d["load_c_omega_alpha"], d["alpha_rms_init"],
                     d["ground_lag_s"]])


@njit
def _spring(z: float, a: float, b: float, ratio: float) -> float:
    x = abs(z)
    if x <= a:
        return 0.0
    m = x - a if (b <= 0.0 or x <= b) else (b - a) + ratio * (x - b)
    return m if z > 0.0 else -m


@njit
def _g(z: float, zd: float, p: np.ndarray) -> float:
    return p[1] * p[1] * _spring(z, p[2], p[3], p[4]) + p[5] * zd + p[6] * math.tanh(zd / p[7])


@njit
def _static(gl: float, p: np.ndarray) -> float:
    """Twist at rest where the spring carries ``gl`` (rad/s^2 units of ``g``), by bisection."""
    w2 = p[1] * p[1]
    span = p[2] + abs(gl) / w2 + 1e-9
    lo, hi = -span, span
    for _ in range(100):
        mid = 0.5 * (lo + hi)
        if w2 * _spring(mid, p[2], p[3], p[4]) < gl:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


@njit
def _load(wbar: float, a2bar: float, p: np.ndarray) -> float:
    a = math.sqrt(a2bar)
    return p[10] + p[11] * wbar + p[12] * a + p[13] * wbar * a


@njit
def _rate(z: float, zd: float, y: float, force: float, dwe: float, p: np.ndarray) -> tuple[float, float, float]:
    """``(z', z'', y')``: ``y`` the dynamometer side's ground torque over ``J_d``, lagged by ``p[15]`` s
    (0: no lag, ``y`` follows at once)."""
    u = p[8] * (dwe - zd)
    if p[15] > 0.0:
        return zd, force - _g(z, zd, p) + y, (u - y) / p[15]
    return zd, force - _g(z, zd, p) + u, 0.0


@njit
def _coupling_kernel(alpha: np.ndarray, omega: np.ndarray, p: np.ndarray, state: np.ndarray,
                     n_sub: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    n = alpha.shape[0]
    z_out, zd_out, g_out = np.empty(n), np.empty(n), np.empty(n)
    z, zd, wbar, a2bar, y = state[0], state[1], state[2], state[3], state[4]
    for k in range(n):
        dt = p[0] / omega[k]
        f = 1.0 - math.exp(-dt / p[9])
        wbar += f * (omega[k] - wbar)
        a2bar += f * (alpha[k] * alpha[k] - a2bar)
        force = alpha[k] + _load(wbar, a2bar, p)
        dwe = omega[k] - wbar
        h = dt / n_sub
        for _ in range(n_sub):
            k1z, k1v, k1y = _rate(z, zd, y, force, dwe, p)
            k2z, k2v, k2y = _rate(z + 0.5 * h * k1z, zd + 0.5 * h * k1v, y + 0.5 * h * k1y, force, dwe, p)
            k3z, k3v, k3y = _rate(z + 0.5 * h * k2z, zd + 0.5 * h * k2v, y + 0.5 * h * k2y, force, dwe, p)
            k4z, k4v, k4y = _rate(z + h * k3z, zd + h * k3v, y + h * k3y, force, dwe, p)
            z += h / 6.0 * (k1z + 2.0 * k2z + 2.0 * k3z + k4z)
            zd += h / 6.0 * (k1v + 2.0 * k2v + 2.0 * k3v + k4v)
            y += h / 6.0 * (k1y + 2.0 * k2y + 2.0 * k3y + k4y)
        z_out[k], zd_out[k], g_out[k] = z, zd, _g(z, zd, p)
    state[0], state[1], state[2], state[3], state[4] = z, zd, wbar, a2bar, y
    return z_out, zd_out, g_out


def initial_state(values: Sequence[float], step_deg: float, omega0_rad_s: float) -> tuple[float, ...]:
    """The state at the start of a record: the static twist of the load at the first speed and the
    training RMS acceleration, at rest."""
    p = _params(values, step_deg)
    a2 = p[14] ** 2
    return (float(_static(float(_load(omega0_rad_s, a2, p)), p)), 0.0, float(omega0_rad_s), float(a2), 0.0)


def coupling_filter(alpha_rad_s2: np.ndarray, omega_rad_s: np.ndarray, step_deg: float, values: Sequence[float],
                    state: Sequence[float] | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray, tuple]:
    """The twist ``z``, its rate and ``g = T_c / J_d`` after every sample, and the state after them.

    Parameters
    ----------
    alpha_rad_s2, omega_rad_s : ndarray (n,)
        Crank acceleration and speed (> 0) per sample of a record segment.
    step_deg : float
        Angle grid step, deg.
    values : sequence of float
        The coupling (:meth:`CouplingFit.prior_options`, :data:`FIELDS` order).
    state : sequence of 5 float, optional
        ``(z, z', omega_bar, alpha^2_bar, y)`` before the first sample; None: the start of a record
        (:func:`initial_state`).
    """
    a = np.ascontiguousarray(alpha_rad_s2, dtype=np.float64)
    w = np.ascontiguousarray(omega_rad_s, dtype=np.float64)
    if len(values) != len(FIELDS):
        raise ValueError(f"coupling: {len(values)} values; expected {len(FIELDS)} ({', '.join(FIELDS)})")
    if a.size == 0:
        return a.copy(), a.copy(), a.copy(), tuple(state) if state is not None else ()
    st = np.array(initial_state(values, step_deg, float(w[0])) if state is None else state, dtype=np.float64)
    z, zd, g = _coupling_kernel(a, w, _params(values, step_deg), st, SUBSTEPS)
    return z, zd, g, tuple(float(x) for x in st)


def decouple(alpha_rad_s2: np.ndarray, omega_rad_s: np.ndarray, step_deg: float, values: Sequence[float],
             state: Sequence[float] | None = None) -> tuple[np.ndarray, tuple]:
    """The engine's own acceleration ``alpha + r g`` (the coupling torque taken out) and the state after it."""
    _, _, g, st = coupling_filter(alpha_rad_s2, omega_rad_s, step_deg, values, state)
    r = float(values[FIELDS.index("inertia_ratio")])
    return np.asarray(alpha_rad_s2, dtype=np.float64) + r * g, st


def spring_twist(z_rad: np.ndarray, lash_deg: float, stop_twist_deg: float, stiffness_ratio: float) -> np.ndarray:
    """``s(z)`` of the module docstring (NumPy, for tests and references)."""
    a = 0.5 * np.radians(lash_deg)
    b = a + np.radians(stop_twist_deg) if stop_twist_deg > 0 else np.inf
    x = np.abs(z_rad)
    m = np.where(x <= a, 0.0, np.where(x <= b, x - a, (b - a) + stiffness_ratio * (x - b)))
    return np.sign(z_rad) * m


def brake_torque_nm(cs: CycleSet) -> float | None:
    """The brake torque of a recording's test point (``test_point.load_nm``), N m; None when not recorded."""
    tp = cs.metadata.get("test_point") if isinstance(cs.metadata, dict) else None
    v = tp.get("load_nm") if isinstance(tp, dict) else None
    return float(v) if isinstance(v, (int, float)) and math.isfinite(v) else None


#: Start of the search (first stage's mode Hz x stop twist deg; the rest at the values below), and the
#: values the other parameters start from: lash 0.5 deg, stop ratio 5, damping ratio 0.05, friction 5
#: rad/s^2, damping to ground 5 1/s (round values of production dual-mass flywheels, not fitted).
GRID_HZ = (2.0, 3.5, 6.0, 10.0, 17.0)
GRID_STOP_DEG = (1.0, 3.0, 8.0)
START = {"lash_deg": 0.5, "stiffness_ratio": 5.0, "zeta": 0.05, "friction_rad_s2": 5.0, "ground_per_s": 5.0}
#: Dynamometer-side inertia over the engine's to start from when the linear fit gives none.
INERTIA_RATIO_START = 3.0
#: Passes over a run's first cycle that start its twist in the identification (:func:`warm_state`; chosen).
WARMUP_PASSES = 3
#: Friction (rad/s^2) and damping to ground (1/s) of the start at the linear fit's mode: next to none.
LINEAR_START_FRICTION = 0.01


def _unpack(x: np.ndarray) -> dict[str, float] | None:
    d = {"hz": math.exp(x[0]), "lash_deg": float(x[1]), "stop_twist_deg": float(x[2]),
         "stiffness_ratio": 1.0 + math.exp(x[3]), "zeta": math.exp(x[4]), "friction_rad_s2": math.exp(x[5]),
         "ground_per_s": math.exp(x[6])}
    ok = 0.0 <= d["lash_deg"] < 10.0 and 0.0 <= d["stop_twist_deg"] < 60.0 and d["zeta"] < 0.95 and d["hz"] < 200
    return d if ok else None


def _pack(d: dict[str, float]) -> np.ndarray:
    return np.array([math.log(d["hz"]), d["lash_deg"], d["stop_twist_deg"], math.log(max(d["stiffness_ratio"] - 1.0,
                     1e-3)), math.log(d["zeta"]), math.log(d["friction_rad_s2"]), math.log(d["ground_per_s"])])


def warm_state(rows: Any, values: Sequence[float]) -> tuple:
    """The state a run's first cycle returns the coupling to after :data:`WARMUP_PASSES` passes over it from
    rest (an approximation of its periodic steady state, as the linear identification starts from)."""
    first = slice(0, rows.samples_per_cycle)
    state: tuple | None = None
    for _ in range(WARMUP_PASSES):
        state = coupling_filter(rows.alpha[first], rows.omega[first], rows.step_deg, values, state)[3]
    assert state is not None  # WARMUP_PASSES >= 1
    return state


def _design(runs: Sequence[tuple[Any, float]], d: dict[str, float], jd: float) -> tuple[np.ndarray, np.ndarray]:
    """The torque balance's columns (J_0, m, c_1, J_d, C_r...) over the fitted samples of ``runs`` ((rows,
    brake torque N m) pairs) with the coupling ``d`` (:data:`FIELDS` keys) on ``J_d``, and the gas torque."""
    blocks, ys = [], []
    for i, (r, t) in enumerate(runs):
        vals = [d.get(k, 0.0) for k in FIELDS]
        vals[FIELDS.index("load_c0")] = t / jd
        g = coupling_filter(r.alpha, r.omega, r.step_deg, vals, warm_state(r, vals))[2]
        k = r.keep
        consts = np.zeros((int(k.sum()), len(runs)))
        consts[:, i] = 1.0
        blocks.append(np.column_stack([r.alpha[k], r.recip[k], r.omega[k] - r.omega[k].mean(), g[k], consts]))
        ys.append(r.torque[k])
    return np.concatenate(blocks), np.concatenate(ys)


def _solve(runs: Sequence[tuple[Any, float]], d: dict[str, float], jd: float) -> tuple[np.ndarray, float]:
    """Least squares of :func:`_design`: coefficients and the RMS torque residual, N m."""
    a, y = _design(runs, d, jd)
    scale = np.sqrt((a * a).mean(axis=0))
    scale[scale == 0.0] = 1.0
    coef = np.linalg.lstsq(a / scale, y, rcond=None)[0] / scale
    return coef, float(np.sqrt(np.mean((y - a @ coef) ** 2)))


def fit_runs(runs: Sequence[tuple[Any, float]], jd_kg_m2: float, *, maxiter: int = 300,
             starts: Sequence[dict[str, float]] = ()) -> tuple[dict[str, float], float, np.ndarray, float]:
    """The search of :func:`identify_coupling` on torque-balance rows: ``runs`` of ``(rows, brake torque
    N m)`` (rows as :func:`crankpress.model.driveline.torque_rows` gives them), ``J_d`` to start from.

    ``starts``: more starting points beside the grid (e.g. the linear fit's mode, :func:`identify_coupling`).
    Returns the coupling (:data:`FIELDS` keys of the search), ``J_d``, the coefficients of
    :func:`_design` and the RMS torque residual, N m.
    """
    from scipy.optimize import minimize

    jd = float(jd_kg_m2)
    grid = [{**START, "hz": f, "stop_twist_deg": s} for f in GRID_HZ for s in GRID_STOP_DEG]
    best = min([*grid, *starts], key=lambda d: _solve(runs, d, jd)[1])
    for _ in range(2):
        def objective(x: np.ndarray, jd: float = jd) -> float:
            d = _unpack(x)
            return _solve(runs, d, jd)[1] if d is not None else np.inf

        res = minimize(objective, _pack(best), method="Nelder-Mead",
                       options={"maxiter": maxiter, "xatol": 1e-3, "fatol": 1e-6})
        best = _unpack(res.x) or best
        coef = _solve(runs, best, jd)[0]
        if coef[3] > 0.0:
            jd = float(coef[3])
    coef, rms = _solve(runs, best, jd)
    return best, jd, coef, rms


def identify_coupling(sets: Sequence[CycleSet], fit_cycles: Sequence[np.ndarray], *, linear: Any = None,
                      maxiter: int = 300) -> CouplingFit | None:
    """The nonlinear coupling that best explains the training cycles' torque balance.

    ``J_0 alpha + m sum_c (x_c'^2 alpha + x_c' x_c'' omega^2) + J_d g(z, z') + c_1 omega + C_r = T_gas``
    (:func:`crankpress.model.driveline.torque_rows`), ``z`` from :func:`coupling_filter` with each
    recording's brake torque (:func:`brake_torque_nm`) as a constant load. For each parameter set the
    rest is linear least squares; a grid over the first stage's mode and the stop twist, then
    Nelder-Mead on all seven, with ``J_d`` updated from the fitted coefficient and the search run
    once more. ``linear``: the linear :class:`~crankpress.model.driveline.DrivelineFit` of the same
    cycles (its inertia starts ``J_d``; its residuals are the rule's reference). Returns None when a
    recording has no brake torque.
    """
    from .driveline import torque_rows

    given = [brake_torque_nm(cs) for cs in sets]
    loads = [float(v) for v in given if v is not None]
    if len(loads) != len(given):
        return None
    runs = [(r, t) for cs, c, t in zip(sets, fit_cycles, loads, strict=True)
            for r in torque_rows(cs, np.asarray(c))]
    mean_j = float(np.mean([r.mean_recip_inertia_per_kg for r, _ in runs]))

    je0 = float(getattr(linear, "engine_inertia_kg_m2", float("nan")))
    ratio0 = float(getattr(linear, "inertia_ratio", float("nan")))
    if not (je0 > 0.0):
        a0, y0 = _design(runs, {**START, "hz": 5.0}, 1.0)
        c0 = np.linalg.lstsq(a0[:, [0, 1, 2, *range(4, a0.shape[1])]], y0, rcond=None)[0]
        je0 = float(c0[0] + c0[1] * mean_j)
    # the linear fit's mode as one more start (no free play, no stop, next to no friction): on a linear
    # driveline the search then starts at least as well as the linear fit
    hz0, zeta0 = float(getattr(linear, "hz", float("nan"))), float(getattr(linear, "zeta", float("nan")))
    starts = [{**START, "hz": hz0, "zeta": zeta0, "lash_deg": 0.0, "stop_twist_deg": 0.0,
               "friction_rad_s2": LINEAR_START_FRICTION, "ground_per_s": LINEAR_START_FRICTION}] \
        if hz0 > 0.0 and 0.0 < zeta0 < 0.95 else []
    best, jd, coef, rms = fit_runs(runs, je0 * (ratio0 if ratio0 > 0.0 else INERTIA_RATIO_START), maxiter=maxiter,
                                   starts=starts)
    je = float(coef[0] + coef[1] * mean_j)
    # the load plane: T_load / J_d against the recordings' mean speed and RMS acceleration
    feats, target = [], []
    for cs, c, t in zip(sets, fit_cycles, loads, strict=True):
        idx = np.asarray(c, dtype=np.intp)
        w, a = float(cs.omega_rad_s[idx].mean()), float(np.sqrt((cs.alpha_rad_s2[idx] ** 2).mean()))
        feats.append([1.0, w, a, w * a])
        target.append(t / jd)
    lc = np.linalg.lstsq(np.array(feats), np.array(target), rcond=None)[0]
    a_init = float(np.mean([f[2] for f in feats]))
    return CouplingFit(**best, inertia_ratio=jd / je if je > 0 else float("nan"), load_c0=float(lc[0]),
                       load_c_omega=float(lc[1]), load_c_alpha=float(lc[2]), load_c_omega_alpha=float(lc[3]),
                       alpha_rms_init=a_init, rms_nm=rms,
                       rms_linear_nm=float(getattr(linear, "rms_nm", float("nan"))),
                       rms_without_nm=float(getattr(linear, "rms_without_nm", float("nan"))))
