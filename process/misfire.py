"""Misfire from crank kinematics alone: the on-board-diagnostics method, per firing.

Each firing of cylinder ``c`` at ``theta_f`` (its firing TDC in the convention frame) owns the
firing interval from ``theta_f`` to the next firing TDC (``720 / n_cylinders`` when the cylinders fire
evenly; 270 and 450 deg on a V-twin at 0 / 270 deg), cut into :attr:`MisfireConfig.sub_windows`
equal sub-windows (unevenly firing cylinders: into sub-windows of one crank angle for every firing,
:func:`sample_counts`); the mean crank speed over each (the angle over the time the kinematics grid
took for it, the classic segment time) is one sample of a speed series with ``sub_windows``
samples per firing. Processing, sample by sample:

1. the cylinder's *reference pattern* (per cylinder and sub-window, an exponential mean over its
   recent firings rated fired) is subtracted: what remains is the deviation from how this
   cylinder's firings usually look at this speed (a driveline or torsional mode inside the speed
   range makes that pattern anything; it is learnt, not assumed);
2. a linear predictor (an autoregression over the previous :attr:`MisfireConfig.predictor_cycles`
   engine cycles of deviations and a constant, least squares on the recording's own samples with
   forgetting) predicts the deviation from the ones before: the ringing of the driveline after a
   disturbance, a speed ramp, a load transient are predicted and drop out. Firings rated fired
   within :attr:`MisfireConfig.outlier` teach it, and so does every firing within its reach after
   a misfire (how the driveline rings after one);
3. the firing's *innovation* (its sub-windows' deviations minus predictions, averaged) over the
   running RMS of that mean on fired firings away from misfires is about white noise; a misfire,
   which the past does not predict, leaves the crank slower than predicted. A firing within the
   predictor's reach after a misfire is rated against the running mean (only where it is
   positive: slower than usual) and scatter of the firings at its distance after one.

The roughness of a firing has the sign that makes "slower" positive (about 0 +- 1 when fired);
above :attr:`MisfireConfig.threshold` the firing is a misfire. The first
:attr:`MisfireConfig.warmup_firings` firings fit the predictor in one robust batch, then are rated
with it; later firings are rated with the predictor of the samples before them (causal). The
first cycles of a kinematics segment, without a full past, are ``UNRATED``. The method, its
settings and the measured rates are in docs/processing.md
("Misfire from crank kinematics").

Stage contract: ``misfire_step(state, kinematics_block) -> (state, [MisfireCheck, ...])`` and
``misfire_flush(state)``; pure and independent of how the kinematics were cut into blocks. A
new kinematics segment (after an excluded revolution) starts the speed series afresh; the
predictor and the reference pattern are kept.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numba
import numpy as np

from ..conventions import CYCLE_DEG
from ..recording import blocks as B
from .metrics import _solve_small
from .state import evolve


@dataclass(frozen=True)
class MisfireConfig:
    """Settings of the misfire stage.

    Parameters
    ----------
    firing_tdc_deg : tuple of float
        Firing TDC of every cylinder in the convention frame, deg (the engine's, corrected).
    sub_windows : int
        Mean-speed samples per firing interval.
    window_offset_deg : float
        Start of the firing's speed window after its firing TDC, deg.
    predictor_cycles : int
        Engine cycles of past samples the predictor uses.
    threshold : float
        Roughness above which a firing is a misfire (chosen on tuning points, docs/processing.md).
    warmup_firings : int
        Firings fitted in one batch before the first is rated (at least the predictor's taps).
    forgetting_samples : float
        Memory of the predictor's least squares and of the innovation RMS, samples.
    reference_firings : float
        Memory of the reference pattern, firings of the cylinder.
    outlier : float
        Firings whose roughness is beyond this (either sign) do not update the predictor or the RMS.
    after_misfires : float
        Memory of the mean and scatter of the firings at each distance after a misfire, misfires.
    """

    firing_tdc_deg: tuple = (0.0, 240.0, 480.0)
    sub_windows: int = 2
    window_offset_deg: float = 0.0
    predictor_cycles: int = 3
    threshold: float = 4.0
    warmup_firings: int = 300
    forgetting_samples: float = 4000.0
    reference_firings: float = 16.0
    outlier: float = 2.5
    after_misfires: float = 32.0

    @property
    def n_cylinders(self) -> int:
        return len(self.firing_tdc_deg)

    @property
    def taps(self) -> int:
        """Past samples the predictor uses: :attr:`predictor_cycles` engine cycles of samples
        (:func:`sample_counts`)."""
        return self.predictor_cycles * int(sum(sample_counts(self)))

    def __post_init__(self) -> None:
        if not self.firing_tdc_deg:
            raise ValueError("MisfireConfig.firing_tdc_deg: no cylinder")
        if self.sub_windows < 1 or self.predictor_cycles < 1:
            raise ValueError("MisfireConfig: sub_windows and predictor_cycles must be >= 1")
        if self.warmup_firings < self.min_warmup_firings:
            raise ValueError(f"MisfireConfig.warmup_firings = {self.warmup_firings} is too few for "
                             f"{self.taps} predictor taps: give at least {self.min_warmup_firings}")

    @property
    def min_warmup_firings(self) -> int:
        """Firings the batch fit needs at least: its history, then twice the taps' samples."""
        return -(-((3 * self.taps + 2) * self.n_cylinders) // int(sum(sample_counts(self))))


def _empty() -> np.ndarray:
    return np.zeros(0)


@dataclass(frozen=True)
class MisfireState:
    """What the stage carries between kinematics blocks."""

    config: MisfireConfig
    segment: int = -1
    theta_deg: np.ndarray = field(default_factory=_empty)  # grid angles of the open segment not yet used
    t_s: np.ndarray = field(default_factory=_empty)
    next_firing: int = -1  # index of the next firing to rate (firing j: cylinder order j mod n, cycle j // n)
    history: np.ndarray = field(default_factory=_empty)  # the last `taps` deviations of the open segment
    seg_samples: int = 0  # samples of the open segment so far
    since_misfire: int = 1 << 30  # firings of the open segment since the last one rated a misfire
    reference: np.ndarray | None = None  # (n_cylinders, most samples + 1) reference speeds, rad/s, and firings in them
    gram: np.ndarray | None = None  # least-squares normal equations of the predictor (taps + 1)^2
    moment: np.ndarray | None = None
    mean_square: float = 0.0  # running mean square of the innovations
    after_stats: np.ndarray | None = None  # per firing after a misfire (reach of them): mean, then mean square
    warmup: tuple = ()  # (segment, full history, cylinder, cycle, angle, time, deviations, speeds) until the batch fit


def misfire_init(config: MisfireConfig) -> MisfireState:
    """Fresh state."""
    return MisfireState(config)


@functools.lru_cache(maxsize=64)
def _firings(cfg: MisfireConfig) -> tuple[tuple, tuple]:
    """Cylinders (1-based) in firing order and their firing TDCs within the cycle, deg."""
    tdc = np.asarray(cfg.firing_tdc_deg, dtype=np.float64)
    order = np.argsort(np.mod(tdc, CYCLE_DEG), kind="stable")
    return tuple(int(c) + 1 for c in order), tuple(float(a) for a in np.mod(tdc[order], CYCLE_DEG))


@functools.lru_cache(maxsize=64)
def _intervals_deg(cfg: MisfireConfig) -> np.ndarray:
    """The firing interval of each firing of :func:`_firings` (its TDC to the next firing TDC), deg."""
    tdc = np.asarray(_firings(cfg)[1], dtype=np.float64)
    gaps = np.diff(np.append(tdc, tdc[0] + CYCLE_DEG))
    gaps.setflags(write=False)
    return gaps


@functools.lru_cache(maxsize=64)
def sample_counts(cfg: MisfireConfig) -> np.ndarray:
    """Speed samples of each firing of :func:`_firings` (in firing order): :attr:`MisfireConfig.sub_windows`
    when the cylinders fire evenly. When they do not, every sample spans the same crank angle, the
    largest that divides every firing interval with at least ``sub_windows`` samples in the shortest
    (a V-twin at 0 / 270 deg: 90 deg, 3 samples for the 270 deg interval and 5 for the 450 deg one; an
    odd-fire V6 at 90 / 150 deg: 30 deg, 3 and 5), so that the predictor, common to every firing, sees a
    series sampled evenly in crank angle (with equal halves of unequal intervals, the interval of a
    sample changed from firing to firing and the predictor's lags meant other angles: a misfire of the
    long interval's cylinder showed mostly in the next firing). Intervals without such an angle within
    four times ``sub_windows`` samples in the shortest keep ``sub_windows`` each."""
    gaps = _intervals_deg(cfg)
    sw = cfg.sub_windows
    out = np.full(gaps.shape[0], sw, dtype=np.int64)
    if np.allclose(gaps, gaps[0], rtol=0.0, atol=1e-9):
        out.setflags(write=False)
        return out
    for j in range(sw, 4 * sw + 1):
        k = gaps / (float(gaps.min()) / j)
        if np.all(np.abs(k - np.round(k)) < 1e-6):
            out = np.round(k).astype(np.int64)
            break
    out.setflags(write=False)
    return out


def _firing_angle_deg(cfg: MisfireConfig, j: int) -> tuple[int, int, float]:
    """Cylinder, cycle and firing TDC (deg) of firing ``j``."""
    cyl, tdc = _firings(cfg)
    n = cfg.n_cylinders
    k, m = divmod(j, n)
    ang = CYCLE_DEG * k + float(tdc[m])
    cycle = int(math.floor((ang - cfg.firing_tdc_deg[cyl[m] - 1] + 360.0) / CYCLE_DEG))
    return int(cyl[m]), cycle, ang


def _first_firing(cfg: MisfireConfig, theta0_deg: float) -> int:
    """The first firing whose interval starts at or after ``theta0_deg``."""
    cyl, tdc = _firings(cfg)
    n = cfg.n_cylinders
    j = int(math.floor(theta0_deg / CYCLE_DEG)) * n - n
    while _firing_angle_deg(cfg, j)[2] < theta0_deg - 1e-9:
        j += 1
    return j


def _solve(gram: np.ndarray, moment: np.ndarray) -> np.ndarray:
    ridge = 1e-9 * (np.trace(gram) / gram.shape[0] + 1e-30)
    return np.linalg.solve(gram + ridge * np.eye(gram.shape[0]), moment)


def misfire_step(state: MisfireState, block: B.Kinematics) -> tuple[MisfireState, list]:
    """Add one kinematics block; return the new state and the firings now rated."""
    out: list = []
    cfg = state.config
    if not len(block):
        return state, out
    theta = (block.first_index + np.arange(len(block))) * block.step_deg + block.frame_offset_deg
    if block.segment != state.segment:
        state = evolve(state, segment=block.segment, theta_deg=theta, t_s=np.asarray(block.t_s, dtype=np.float64),
                       next_firing=_first_firing(cfg, float(theta[0])), history=_empty(), seg_samples=0,
                       since_misfire=1 << 30)
    else:
        state = evolve(state, theta_deg=np.concatenate((state.theta_deg, theta)),
                       t_s=np.concatenate((state.t_s, block.t_s)))
    cyl_order, tdc_in_cycle = _firings(cfg)
    n_cyl = cfg.n_cylinders
    j0 = state.next_firing
    # every firing whose window ends inside the buffer (the firing angles, and where their windows end,
    # rise with j)
    gaps = _intervals_deg(cfg)
    last_deg = float(state.theta_deg[-1]) - cfg.window_offset_deg
    js = np.arange(j0, j0 + n_cyl * (int((last_deg - _firing_angle_deg(cfg, j0)[2]) // CYCLE_DEG) + 2))
    ang_deg = CYCLE_DEG * (js // n_cyl) + np.asarray(tdc_in_cycle)[js % n_cyl]
    inside = ang_deg + gaps[js % n_cyl] <= last_deg
    js, ang_deg = js[inside], ang_deg[inside]
    j = j0 + js.shape[0]
    keep = max(int(np.searchsorted(state.theta_deg, _firing_angle_deg(cfg, j)[2], side="right")) - 2, 0)
    if js.shape[0]:
        cyl = np.asarray(cyl_order)[js % n_cyl]
        own_tdc = np.asarray(cfg.firing_tdc_deg)[cyl - 1]
        cycle = np.floor((ang_deg - own_tdc + 360.0) / CYCLE_DEG).astype(np.int64)
        counts = sample_counts(cfg)[js % n_cyl]
        # each firing's sample edges (a firing of fewer samples than the most repeats its last edge: NaN speeds)
        step = np.minimum(np.arange(int(counts.max()) + 1)[None, :], counts[:, None])
        edges = ang_deg[:, None] + cfg.window_offset_deg + step * (gaps[js % n_cyl] / counts)[:, None]
        times = np.interp(edges.ravel(), state.theta_deg, state.t_s).reshape(edges.shape)
        with np.errstate(invalid="ignore", divide="ignore"):
            speeds = np.radians(np.diff(edges, axis=1)) / np.diff(times, axis=1)
        t_tdc = np.interp(ang_deg, state.theta_deg, state.t_s)
        firings = list(zip(cyl.tolist(), cycle.tolist(), ang_deg.tolist()))
        state = _add_firings(state, firings, speeds, t_tdc, out)
    return evolve(state, next_firing=j, theta_deg=state.theta_deg[keep:], t_s=state.t_s[keep:]), out


def _add_firings(state: MisfireState, firings: list, speeds: np.ndarray, t_tdc: np.ndarray,
                 out: list) -> MisfireState:
    """Rate the firings (cylinder, cycle, angle) with their sub-window speeds, or hold them for the
    warm-up batch (:func:`_fit_warmup` once there are :attr:`MisfireConfig.warmup_firings`)."""
    cfg = state.config
    slot = {c: m for m, c in enumerate(_firings(cfg)[0])}
    counts = sample_counts(cfg)
    n_samples = np.array([counts[slot[f[0]]] for f in firings], dtype=np.int64)
    width = speeds.shape[1]
    # the mean innovation of k samples, scaled as one of sub_windows samples (1 when the cylinders fire evenly)
    norm = np.sqrt(n_samples / cfg.sub_windows)
    i = 0
    while i < len(firings):
        if state.gram is None:
            n = min(len(firings) - i, cfg.warmup_firings - len(state.warmup))
            mode = 0
        else:
            n = len(firings) - i
            mode = 1
        cyl_idx = np.array([f[0] - 1 for f in firings[i:i + n]], dtype=np.int64)
        ref = state.reference.copy() if state.reference is not None else np.full(
            (cfg.n_cylinders, int(counts.max()) + 1), np.nan)
        hist = np.zeros(cfg.taps)
        n_hist = np.array([min(state.history.shape[0], cfg.taps), state.seg_samples, state.since_misfire],
                          dtype=np.int64)
        hist[cfg.taps - n_hist[0]:] = state.history[state.history.shape[0] - n_hist[0]:]
        gram = state.gram.copy() if state.gram is not None else np.zeros((1, 1))
        moment = state.moment.copy() if state.moment is not None else np.zeros(1)
        reach = cfg.predictor_cycles * cfg.n_cylinders
        after0 = state.after_stats if state.after_stats is not None else np.concatenate(
            (np.zeros(reach), np.full(reach, state.mean_square)))
        ms = np.concatenate(([state.mean_square], after0))
        dev = np.full((n, width), np.nan)
        rough = np.empty(n)
        rating = np.empty(n, dtype=np.int64)
        _rate_firings(mode, speeds[i:i + n], n_samples[i:i + n], norm[i:i + n], cyl_idx, ref, hist, n_hist, gram,
                      moment, ms, dev, rough, rating,
                      cfg.taps, cfg.threshold, cfg.outlier, 1.0 - 1.0 / cfg.forgetting_samples,
                      cfg.predictor_cycles * cfg.n_cylinders, cfg.reference_firings, cfg.after_misfires)
        history = hist[cfg.taps - n_hist[0]:].copy()
        chunk = firings[i:i + n]
        if mode == 0:
            held = state.warmup + tuple((state.segment, bool(rating[q] == 1), c, k, a, float(t_tdc[i + q]),
                                         dev[q, :n_samples[i + q]], speeds[i + q, :n_samples[i + q]])
                                        for q, (c, k, a) in enumerate(chunk))
            state = evolve(state, reference=ref, history=history, seg_samples=int(n_hist[1]), warmup=held)
            if len(held) >= cfg.warmup_firings:
                state = _fit_warmup(state, out)
        else:
            thr = cfg.threshold
            out.extend(B.MisfireCheck(k, c, a, r, thr, m, t) for (c, k, a), r, m, t in
                       zip(chunk, rough.tolist(), rating.tolist(), t_tdc[i:i + n].tolist()))
            state = evolve(state, reference=ref, history=history, seg_samples=int(n_hist[1]),
                           since_misfire=int(n_hist[2]), gram=gram, moment=moment, mean_square=float(ms[0]),
                           after_stats=ms[1:].copy())
        i += n
    return state


@numba.njit(cache=True, nogil=True)
def _solve_ridged(gram, moment):
    """``coef`` of ``(gram + ridge I) coef = moment`` (``gram`` (p, p), ``moment`` (p,)), the ridge
    as in :func:`_solve`, by the metrics' small elimination (numba's ``np.linalg.solve`` calls
    LAPACK through ``scipy.linalg``, whose import on the first call was 0.2 s of every ``process``)."""
    p = gram.shape[0]
    return _solve_small(gram + (1e-9 * (np.trace(gram) / p + 1e-30)) * np.eye(p), moment.copy())


@numba.njit(cache=True, nogil=True)
def _rate_firings(mode, speeds, n_samples, norm, cyl_idx, ref, hist, n_hist, gram, moment, ms, dev, rough, rating,
                  taps, threshold, outlier, lam, reach, ref_firings, after_misfires):
    """The per-firing arithmetic of the stage, in place on ``ref``, ``hist`` (the last ``taps``
    deviations, newest last, ``n_hist[0]`` of them valid), ``n_hist`` (valid history, samples of
    the segment, firings since a misfire), ``gram``, ``moment``, ``ms``.

    ``mode`` 0 (warm-up): only the deviations into ``dev``, ``rating`` 1 where the history was
    full (else 0), the reference updated with every firing. ``mode`` 1: every firing rated
    (``rough``, ``rating`` a MisfireClass value), the predictor, RMS and reference updated. Firing ``q``
    has ``n_samples[q]`` samples (the first of its row of ``speeds``); its mean innovation is scaled by
    ``norm[q]``; the reference's last column counts the firings in it."""
    n, width = speeds.shape
    p = taps + 1
    row = np.empty(p)
    e = np.empty(width)
    rows = np.empty((width, p))
    last = ref.shape[1] - 1
    for q in range(n):
        c = cyl_idx[q]
        sw = n_samples[q]
        if np.isnan(ref[c, 0]):
            for m in range(sw):
                ref[c, m] = speeds[q, m]
            ref[c, last] = 1.0
        for m in range(sw):
            dev[q, m] = speeds[q, m] - ref[c, m]
        full = n_hist[1] >= taps
        misfire = False
        if mode == 0:
            rating[q] = 1 if full else 0
        elif not full:
            rating[q] = 2
            rough[q] = np.nan
        else:
            coef = _solve_ridged(gram, moment)
            for m in range(sw):  # the regressors: the last taps deviations, newest first, and 1
                for k in range(taps):
                    row[k] = hist[taps - 1 - k + m] if k >= m else 0.0
                for k in range(m):
                    row[k] = dev[q, m - 1 - k]
                row[taps] = 1.0
                pred = 0.0
                for k in range(p):
                    pred += row[k] * coef[k]
                    rows[m, k] = row[k]
                e[m] = dev[q, m] - pred
            r = 0.0
            for m in range(sw):
                r -= e[m]
            raw = r / sw * norm[q]
            d = n_hist[2]
            if d < reach:  # a firing after a misfire: against the scatter of firings at its distance
                r = (raw - max(ms[1 + d], 0.0)) / np.sqrt(ms[1 + reach + d])
            else:
                r = raw / np.sqrt(ms[0])
            rough[q] = r
            misfire = r > threshold
            rating[q] = 1 if misfire else 0
            # a firing like the others teaches the predictor and the RMS, and so does each within the
            # predictor's reach after a misfire (how the driveline rings after one)
            clean = abs(r) < outlier and not misfire and n_hist[2] >= reach
            if clean or n_hist[2] < reach:
                for m in range(sw):
                    for a in range(p):
                        moment[a] = lam * moment[a] + rows[m, a] * dev[q, m]
                        for b in range(p):
                            gram[a, b] = lam * gram[a, b] + rows[m, a] * rows[m, b]
            if clean:  # the scale of the roughness: fired firings away from misfires only
                lam_f = lam ** sw
                ms[0] = lam_f * ms[0] + (1.0 - lam_f) * (r * r * ms[0])
            if d < reach and not misfire:
                a_f = 1.0 / after_misfires
                dr = raw - ms[1 + d]
                ms[1 + d] += a_f * dr
                ms[1 + reach + d] = (1.0 - a_f) * ms[1 + reach + d] + a_f * dr * dr
            n_hist[2] = 0 if misfire else n_hist[2] + 1
        if not misfire:
            for m in range(sw):
                ref[c, m] += (speeds[q, m] - ref[c, m]) / min(ref[c, last] + 1.0, ref_firings)
            ref[c, last] += 1.0
        for m in range(sw):  # push the deviations
            for k in range(taps - 1):
                hist[k] = hist[k + 1]
            hist[taps - 1] = dev[q, m]
        n_hist[0] = min(n_hist[0] + sw, taps)
        n_hist[1] += sw


def _update_reference(cfg: MisfireConfig, ref: np.ndarray, cyl: int, speeds: np.ndarray) -> np.ndarray:
    new = ref.copy()
    new[cyl - 1] += (speeds - ref[cyl - 1]) / cfg.reference_firings
    return new


def _check(cfg: MisfireConfig, cycle: int, cyl: int, ang: float, roughness: float, rating: B.MisfireClass,
           t_tdc: float) -> B.MisfireCheck:
    return B.MisfireCheck(cycle=cycle, cylinder=cyl, firing_tdc_deg=ang, roughness=roughness,
                          threshold=cfg.threshold, misfire=int(rating), time_s=t_tdc)


def _fit_warmup(state: MisfireState, out: list) -> MisfireState:
    """The batch fit of the held firings, their ratings, and the predictor's normal equations.

    Five passes, each leaving out the firings whose roughness with the one before is beyond
    :attr:`MisfireConfig.outlier`: the deviations from their median first, then the least squares
    over the samples kept (the scale of the innovations from their median absolute value, in the
    last pass their RMS)."""
    cfg = state.config
    held = state.warmup
    n_held = len(held)
    taps = cfg.taps
    sw = np.array([h[6].shape[0] for h in held], dtype=np.int64)  # the samples of each held firing
    norm = np.sqrt(sw / cfg.sub_windows)  # as in _rate_firings (1 when the cylinders fire evenly)
    seg_id = np.array([h[0] for h in held])
    full = np.repeat(np.array([h[1] for h in held], dtype=bool), sw)
    y_all = np.concatenate([h[6] for h in held]) if held else np.zeros(0)
    sample_owner = np.repeat(np.arange(n_held), sw)
    parts = []
    for s_id in dict.fromkeys(seg_id.tolist()):  # each segment's samples, its history from its start
        idx = np.nonzero(np.repeat(seg_id == s_id, sw))[0]
        pad = np.concatenate((np.zeros(taps), y_all[idx]))
        lags = np.lib.stride_tricks.sliding_window_view(pad, taps)[:idx.shape[0], ::-1]  # newest first
        parts.append((idx, lags))
    phi_all = np.empty((y_all.shape[0], taps + 1))
    phi_all[:, taps] = 1.0
    for idx, lags in parts:
        phi_all[idx, :taps] = lags
    phi, y, who = phi_all[full], y_all[full], sample_owner[full]
    rough = np.full(n_held, np.nan)
    misfire = np.zeros(n_held, dtype=bool)
    if not y.shape[0]:
        out.extend(_check(cfg, cycle, cyl, ang, math.nan, B.MisfireClass.UNRATED, t_tdc)
                   for _s, _f, cyl, cycle, ang, t_tdc, _dev, _sp in held)
        return evolve(state, warmup=())
    keep = np.ones(y.shape[0], dtype=bool)
    after = np.zeros(n_held, dtype=bool)
    reach = cfg.predictor_cycles * cfg.n_cylinders
    dist = np.full(n_held, 1 << 30)
    misfire = np.zeros(n_held, dtype=bool)
    ms = 1.0
    for npass in range(5):
        if npass == 0:  # no predictor yet: the deviations from their median pick out the first outliers
            coef = np.zeros(phi.shape[1])
            coef[-1] = float(np.median(y))
        else:
            coef = _solve(phi[keep].T @ phi[keep], phi[keep].T @ y[keep])
        e = y - phi @ coef
        counts = np.bincount(who, None, n_held)
        mean_e = np.where(counts > 0, -np.bincount(who, e, n_held) / np.maximum(counts, 1), np.nan) * norm
        clean = (np.bincount(who, keep, n_held) > 0) & ~after & (counts > 0)
        if npass < 4:  # a robust scale while misfires may still be among the kept firings
            ms = max((1.4826 * float(np.median(np.abs(mean_e[clean])))) ** 2, 1e-30)
        else:
            ms = max(float(np.mean(mean_e[clean] ** 2)), 1e-30)
        rough = mean_e / math.sqrt(ms)
        after_stats = np.concatenate((np.zeros(reach), np.full(reach, ms)))
        for d in range(reach):  # the firings at distance d after a misfire: their own mean and scatter
            at = dist == d
            sel = at & ~misfire & (counts > 0)
            if sel.sum() >= 8:
                mu = float(np.median(mean_e[sel])) if npass < 4 else float(np.mean(mean_e[sel]))
                sd2 = ((1.4826 * float(np.median(np.abs(mean_e[sel] - mu)))) ** 2 if npass < 4
                       else float(np.mean((mean_e[sel] - mu) ** 2)))
                after_stats[d], after_stats[reach + d] = mu, max(sd2, ms)
            rough[at] = (mean_e[at] - max(after_stats[d], 0.0)) / math.sqrt(after_stats[reach + d])
        misfire = rough > cfg.threshold
        dist = _since_misfire(held, misfire)
        after = dist < reach
        keep = ((np.abs(rough) < cfg.outlier) & ~misfire)[who] | after[who]
    for i, (_s, full, cyl, cycle, ang, t_tdc, _dev, _sp) in enumerate(held):
        rating = (B.MisfireClass.UNRATED if not full else
                  B.MisfireClass.MISFIRE if misfire[i] else B.MisfireClass.FIRED)
        out.append(_check(cfg, cycle, cyl, ang, float(rough[i]) if full else math.nan, rating, t_tdc))
    since = 1 << 30
    for i, h in enumerate(held):  # the open segment's firings since its last misfire
        since = (0 if misfire[i] else since + 1) if h[0] == state.segment else 1 << 30
    return evolve(state, gram=phi[keep].T @ phi[keep], moment=phi[keep].T @ y[keep], mean_square=ms, warmup=(),
                  since_misfire=since, after_stats=after_stats)


def _young_deviations(cfg: MisfireConfig, held: tuple) -> list:
    """The held firings' deviations; those of each cylinder's first :attr:`MisfireConfig.reference_firings`
    firings against the median of its first twice as many (a young exponential reference is not yet the pattern)."""
    devs = [h[6] for h in held]
    n_ref = int(cfg.reference_firings)
    for cyl in dict.fromkeys(h[2] for h in held):
        idx = [i for i, h in enumerate(held) if h[2] == cyl]
        median = np.median(np.array([held[i][7] for i in idx[:2 * n_ref]]), axis=0)
        for i in idx[:n_ref]:
            devs[i] = held[i][7] - median
    return devs


def _since_misfire(held: tuple, misfire: np.ndarray) -> np.ndarray:
    """Firings of each held firing's segment since the last one rated a misfire before it (huge if none)."""
    out = np.zeros(len(held), dtype=np.int64)
    since, seg = 1 << 30, None
    for i, h in enumerate(held):
        if h[0] != seg:
            since, seg = 1 << 30, h[0]
        out[i] = since
        since = 0 if misfire[i] else since + 1
    return out


def misfire_flush(state: MisfireState) -> tuple[MisfireState, list]:
    """End of the record: a warm-up that never filled is fitted on what there is; too few firings
    for the fit (:attr:`MisfireConfig.min_warmup_firings`) are handed on ``UNRATED``."""
    out: list = []
    cfg = state.config
    if state.gram is None and len(state.warmup) >= cfg.min_warmup_firings:
        state = _fit_warmup(state, out)
    elif state.warmup:
        out.extend(_check(cfg, cycle, cyl, ang, math.nan, B.MisfireClass.UNRATED, t_tdc)
                   for _s, _f, cyl, cycle, ang, t_tdc, _dev, _sp in state.warmup)
        state = evolve(state, warmup=())
    return state, out


def pressure_agreement(checks: Sequence[B.MisfireCheck],
                       combustion: Mapping[tuple[int, float], int]) -> dict[int, tuple[int, int, int, int, int]]:
    """How the rated firings of ``checks`` agree with what the measured pressure says they burnt, per
    cylinder: ``(compared, pressure misfires, partial burns rated misfires, false alarms, missed)``.
    ``combustion``: the :class:`~crankpress.recording.blocks.CombustionClass` of each cylinder-cycle,
    keyed by ``(cylinder, firing_tdc_deg)`` (the same firing TDC a check carries). A firing is compared
    when the pressure classified it (not ``UNKNOWN``); a false alarm is a misfire rating on a cycle the
    pressure shows burnt normally, a miss a firing rated fired that the pressure shows misfired; a partial
    burn rated a misfire is counted apart (it lost part of its torque, and the kinematics see that).
    Cylinders without a compared firing are left out."""
    out: dict[int, list[int]] = {}
    for c in checks:
        if c.misfire == B.MisfireClass.UNRATED:
            continue
        cls = combustion.get((c.cylinder, c.firing_tdc_deg), B.CombustionClass.UNKNOWN)
        if cls == B.CombustionClass.UNKNOWN:
            continue
        row = out.setdefault(c.cylinder, [0, 0, 0, 0, 0])
        rated_misfire = c.misfire == B.MisfireClass.MISFIRE
        row[0] += 1
        row[1] += cls == B.CombustionClass.MISFIRE
        row[2] += rated_misfire and cls == B.CombustionClass.PARTIAL_BURN
        row[3] += rated_misfire and cls == B.CombustionClass.NORMAL
        row[4] += not rated_misfire and cls == B.CombustionClass.MISFIRE
    return {cyl: (row[0], row[1], row[2], row[3], row[4]) for cyl, row in sorted(out.items())}


def misfire_lines(checks: list, combustion: Mapping[tuple[int, float], int] | None = None) -> list[str]:
    """What a recording's misfire checks say, one line per cylinder (the summaries of ``info`` and
    ``process``): firings rated, misfires among them (with their share), firings not rated; with the
    pressure's ``combustion`` of the same cycles (:func:`pressure_agreement`), how many misfires the
    pressure shows among the rated firings and the ratings it contradicts."""
    from ..wording import plural

    if not checks:
        return ["  (no firing rated)"]
    agree = pressure_agreement(checks, combustion) if combustion else {}
    lines = []
    for cyl in sorted({c.cylinder for c in checks}):
        mine = [c.misfire for c in checks if c.cylinder == cyl]
        rated = sum(1 for m in mine if m != B.MisfireClass.UNRATED)
        n_mis = sum(1 for m in mine if m == B.MisfireClass.MISFIRE)
        share = f" ({100.0 * n_mis / rated:.1f} %)" if rated else ""
        unrated = len(mine) - rated
        line = (f"  cylinder {cyl}: {plural(n_mis, 'misfire')} in {plural(rated, 'firing')} rated{share}"
                + (f", {unrated} not rated (a segment's first cycles)" if unrated else ""))
        if cyl in agree:
            compared, burnt_none, partial, false_alarms, missed = agree[cyl]
            line += (f"; the measured pressure: {plural(burnt_none, 'misfire')} in {compared} compared, "
                     + (f"{plural(partial, 'partial burn')} rated misfires, " if partial else "")
                     + f"{plural(false_alarms, 'false alarm')}, {missed} missed")
        lines.append(line)
    return lines
