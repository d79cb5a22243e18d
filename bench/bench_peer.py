"""crankpress against a NumPy/SciPy peer: a whole-file script of the processing chain.

The peer is written from the method (docs/method.md sections 2-4, docs/processing-pressure.md
steps 1-6), not from crankpress's kernels. It takes the raw blocks of a recording as NumPy
arrays (read with crankpress's reader; that read is timed apart, as "reading") and does, on
whole arrays:

* counter timestamps (edge-timestamp counters only) -> edge times: the 32-bit wrap undone by
  differences modulo 2^32, ticks since the start trigger;
* every 360-ppr edge its revolution (only the edge count of a revolution is checked) and mark
  index; its crank angle ``360 r + mark_deg[k]`` from the coast-down calibration table (nominal
  degrees without one) plus the index edge's angle after the firing TDC of cylinder 1 (the TDC
  offsets of crankpress's engine description of the recording);
* the time of every 1-deg grid angle (``np.interp``), speed and acceleration by
  ``np.gradient``, both order-filtered by ``sosfiltfilt`` with the method's Chebyshev II
  (8 poles, 30 dB, edge at the 18th order);
* the time of every 0.1-deg grid angle (``np.interp``), each channel's ADC codes there
  (linear between its uniform samples) and -> bar;
* the firing TDC's phase (0 or 360 deg) from the pressure after each candidate;
* pegging: a knot at every intake BDC of every cylinder, the manifold pressure minus the
  cylinder's over +-2.5 deg (without a manifold channel: a least-squares fit of
  ``p + dp = C V^-1.32`` over -100..-30 deg), linear between knots;
* per cylinder cycle (-360..360 deg around its firing TDC, as rows of one array): Pmax and
  its angle (a least-squares quartic over +-8 deg around the highest sample in -90..120
  deg), net IMEP (trapezoidal ``sum p dV / V_s``, the volume from crankpress's
  ``EngineGeometry.cylinder_volume_m3``, the slider-crank formula), MFB10/50/90 from a
  single-zone apparent heat release with n = 1.30 over -60..110 deg.

What the peer does NOT do, and crankpress does: the glitch check of revolutions and
restarting the filter after a rejected revolution (a cycle touching a revolution without
360 edges is only left out); streaming
(bounded memory, chunk-size invariance, live sources); the local cubic time map and the
4-point cubic of the ADC samples (the peer interpolates linearly); the 1-deg pressure grid
through the Kaiser FIR; the merged trace; the pegging drift check and the other pegging
methods; the quartic's narrowed window on sharp peaks; gross IMEP, PMEP, MFB05, burn
durations, polytropic indices, dp/dtheta, Woschni wall heat, combustion class, knock,
misfire from kinematics, the saturation check of the raw samples, the TDC offset check,
markers and flags, the cam, the 60-2 tooth wheel, CAN results and writing anything.

The default recording is the nominal test point (1000 rpm 10 Nm, ``--cycles`` 400: 48 s)
of a simulated engine (``--engine``, a key of ``crankpress.cli.study.SIM_ENGINES``;
``--cylinders 4`` makes it an in-line four), recorded once into a temporary directory and
processed with its own coast-down calibration; ``--recording`` and ``--encoder`` take a
raw encoder recording of your own and its calibration table.

Measured, median of ``--repeat`` runs, (a), (b), (c) and the peer's reading alternating:

(a) the peer's processing of the arrays (excluding its reading);
(b) crankpress's processing of the raw blocks read beforehand, in memory: the offline runs
    of ``COALESCE_S`` seconds through :func:`crankpress.process.pipeline.run`
    (bench/bench_process.py's "processing only");
(c) crankpress read + process from the file, as ``crankpress process`` does it:
    :func:`crankpress.process.offline.raw_runs` (reading in a reader thread beside the chain)
    into :func:`crankpress.process.pipeline.run`, without writing a derived file (the peer writes none).

Prints (b)/(a) (acceptance: <= 0.8) and (c)/(a) (acceptance: <= 1.5), each the median of
the runs' ratios, and the agreement of the cylinder cycles both produce: the median absolute
difference of Pmax, its angle, net IMEP and MFB50, and the median relative difference of
the filtered crank speed.

    python bench/bench_peer.py [--repeat 5] [--engine c] [--cylinders 4] [--cycles 400]
    python bench/bench_peer.py --recording FILE [--encoder CALIBRATION.json] [--pegging polytropic]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy import signal

from crankpress.process import pipeline as P
from crankpress.process.calibration import EncoderCalibration, calibrate_from_blocks
from crankpress.process.coalesce import coalesce
from crankpress.process.offline import COALESCE_S, raw_runs
from crankpress.recording.blocks import AnalogBlock, CounterBlock, CounterKind, CycleMetrics, Kinematics
from crankpress.recording.info import read_info
from crankpress.recording.reader import open_recording

RAW_TOPICS = ["/raw/adc", "/raw/encoder/rev", "/raw/encoder/deg"]
FINE_STEP_DEG = 0.1
GRID_STEP_DEG = 1.0
FILTER_ORDER = 18.0  # order filter edge, in orders of the crank rotation
N_COMPRESSION = 1.32  # polytropic pegging
N_HEAT = 1.30  # apparent heat release


def read_arrays(path) -> dict:
    """The raw blocks of ``path`` as whole arrays: both counter trains and the ADC codes."""
    rev, deg, adc = [], [], []
    channels, rate_hz = None, None
    for _topic, _t, b in open_recording(path).iter_messages(RAW_TOPICS):
        if isinstance(b, AnalogBlock):
            adc.append(b.codes)
            channels, rate_hz = b.channels, b.sample_rate_hz
            if len(adc) == 1:
                first_sample = b.first_sample
        elif isinstance(b, CounterBlock):
            if b.kind != CounterKind.EDGE_TIMESTAMP:
                raise ValueError(f"the peer reads edge-timestamp counters, not {b.kind.name} ({b.channel})")
            (rev if b.channel == "rev" else deg).append(b.ticks)
            timebase_hz, bits = b.timebase_hz, b.bits
    return {"rev": np.concatenate(rev), "deg": np.concatenate(deg), "codes": np.concatenate(adc),
            "channels": channels, "sample_rate_hz": rate_hz, "first_sample": first_sample,
            "timebase_hz": timebase_hz, "bits": bits}


def unwrap_ticks(raw: np.ndarray, origin_raw: int, bits: int) -> np.ndarray:
    """Wrapping counter timestamps -> int64 ticks since the trigger."""
    modulus = 1 << bits
    raw = raw.astype(np.int64)
    first = (raw[0] - origin_raw) % modulus
    if first >= modulus // 2:
        first -= modulus
    out = np.empty_like(raw)
    out[0] = first
    out[1:] = first + np.cumsum(np.diff(raw) % modulus)
    return out


def peer_process(a: dict, *, trigger_raw: int | None, mark_deg: np.ndarray, geometry, tdc_offset_deg: float,
                 cylinder_tdc_offset_deg, pegging: str) -> dict:
    """The chain on whole arrays: kinematics on the 1-deg grid and the per-cylinder-cycle figures.

    ``pegging`` is "manifold" (two-BDC on the ``p_man`` channel) or "polytropic"."""
    tb = a["timebase_hz"]
    # the TDC offsets of the engine description: the index edge lies at tdc_offset_deg - (correction of
    # cylinder 1) after the firing TDC of cylinder 1, and each cylinder's firing TDC moves by its correction
    corr = np.zeros(geometry.n_cylinders) if cylinder_tdc_offset_deg is None else np.asarray(cylinder_tdc_offset_deg)
    index_deg = (tdc_offset_deg or 0.0) - corr[0]
    origin = int(a["rev"][0]) if trigger_raw is None else trigger_raw
    t_rev_s = unwrap_ticks(a["rev"], origin, a["bits"]) / tb
    t_deg_s = unwrap_ticks(a["deg"], origin, a["bits"]) / tb
    ppr = mark_deg.shape[0]

    # each 360-ppr edge: its revolution (the 1-ppr edge before it; an edge up to a quarter of a mark
    # pitch before the 1-ppr edge is mark 0 of its revolution) and its mark index
    quarter_mark_s = 0.25 * np.median(np.diff(t_deg_s))
    rev = np.searchsorted(t_rev_s - quarter_mark_s, t_deg_s, side="right") - 1
    counts = np.bincount(rev[rev >= 0], minlength=len(t_rev_s))
    first_of_rev = np.searchsorted(rev, np.arange(len(t_rev_s)))
    ok = (rev >= 0) & (rev < len(t_rev_s) - 1)
    ok[ok] &= counts[rev[ok]] == ppr  # a revolution without exactly ppr edges is unusable
    k = np.arange(len(t_deg_s)) - first_of_rev[np.clip(rev, 0, None)]
    r0 = int(np.argmin(np.abs(t_rev_s)))  # the 1-ppr edge at the trigger is angle 0
    edge_deg = 360.0 * (rev[ok] - r0) + mark_deg[k[ok]] + index_deg  # 0 deg: firing TDC of cylinder 1
    edge_s = t_deg_s[ok]
    bad_rev_deg = 360.0 * (np.flatnonzero(counts[:-1] != ppr) - r0)

    # kinematics on the 1-deg grid, order-filtered zero-phase
    theta = np.arange(np.ceil(edge_deg[0]), np.floor(edge_deg[-1]) + 1.0, GRID_STEP_DEG)
    t_s = np.interp(theta, edge_deg, edge_s)
    omega_raw = np.deg2rad(GRID_STEP_DEG) / np.gradient(t_s)
    alpha_raw = np.gradient(omega_raw, t_s)
    sos = signal.cheby2(8, 30, FILTER_ORDER / (0.5 * 360.0 / GRID_STEP_DEG), output="sos")
    omega = signal.sosfiltfilt(sos, omega_raw)
    alpha = signal.sosfiltfilt(sos, alpha_raw)

    # pressure: codes -> bar, each channel at the times of the fine grid
    ch = a["channels"]
    gain = np.array([c.volts_per_code * c.unit_per_volt for c in ch])
    offset = np.array([c.volts_offset * c.unit_per_volt + c.unit_offset for c in ch])
    names = [c.name for c in ch]
    cyl_cols = [names.index(f"p_cyl{c + 1}") for c in range(geometry.n_cylinders)]
    t0 = a["first_sample"] / a["sample_rate_hz"]
    n_fine_per_deg = int(round(1.0 / FINE_STEP_DEG))
    i0 = int(np.ceil(edge_deg[0] * n_fine_per_deg))
    fine_deg = np.arange(i0, int(np.floor(edge_deg[-1] * n_fine_per_deg)) + 1) * FINE_STEP_DEG
    sample = (np.interp(fine_deg, edge_deg, edge_s) - t0) * a["sample_rate_hz"]
    codes = a["codes"]
    n_adc = codes.shape[0]
    fine_deg = fine_deg[sample <= n_adc - 1]
    sample = sample[: len(fine_deg)]
    i_s = np.minimum(sample.astype(np.int64), n_adc - 2)  # uniform samples: linear by index arithmetic
    f_s = sample - i_s
    p = {}
    for j, col_codes in enumerate(np.ascontiguousarray(codes.T)):
        lo = col_codes[i_s].astype(np.float64)
        v = col_codes[i_s + 1] - lo
        v *= f_s
        v += lo
        v *= gain[j]
        v += offset[j]
        p[j] = v
    theta_fine0 = fine_deg[0]

    def at(deg):  # fine-grid index of an angle
        return np.rint((np.asarray(deg) - theta_fine0) * n_fine_per_deg).astype(np.int64)

    # firing TDC phase: pressure 5..35 deg after the candidate minus 360 deg later, over the cylinders
    tdcs = np.asarray(geometry.firing_tdc_deg) + corr - corr[0]
    k_cyc = np.arange(np.ceil((fine_deg[0] + 360) / 720), np.floor((fine_deg[-1] - 1100) / 720))
    contrast = 0.0
    w = np.arange(5 * n_fine_per_deg, 35 * n_fine_per_deg)
    for c, col in enumerate(cyl_cols):
        base = at(720.0 * k_cyc + tdcs[c])
        contrast += np.mean(p[col][base[:, None] + w]) - np.mean(p[col][base[:, None] + w + 360 * n_fine_per_deg])
    phase_deg = 0.0 if contrast > 0 else 360.0

    # cycles: rows of -360..360 deg around each firing TDC
    span = np.arange(-360 * n_fine_per_deg, 360 * n_fine_per_deg + 1)
    local_deg = span * FINE_STEP_DEG
    vol = geometry.cylinder_volume_m3(local_deg)
    vs = geometry.swept_volume_m3
    w_imep = np.zeros_like(vol)  # trapezoid: sum (p_i + p_i+1)/2 (V_i+1 - V_i) = w . p
    dv = np.diff(vol)
    w_imep[:-1] += 0.5 * dv
    w_imep[1:] += 0.5 * dv
    w_imep /= vs
    pk = (local_deg >= -90) & (local_deg <= 120)
    hr = (local_deg >= -60) & (local_deg <= 110)
    half = 8 * n_fine_per_deg
    x = np.arange(-half, half + 1) * FINE_STEP_DEG
    fit = np.linalg.pinv(np.vander(x, 5, increasing=True))  # quartic coefficients of a +-8 deg window
    xs = np.linspace(-8.0, 8.0, 1601)
    vs_poly = np.vander(xs, 5, increasing=True)
    comp = (local_deg >= -100) & (local_deg <= -30)
    out = {"theta_deg": theta, "t_s": t_s, "omega_rad_s": omega, "alpha_rad_s2": alpha, "cycles": {}}
    if pegging not in ("manifold", "polytropic"):
        raise ValueError(f"the peer pegs by 'manifold' or 'polytropic', not {pegging!r}")
    man = names.index("p_man") if pegging == "manifold" else None
    for c, col in enumerate(cyl_cols):
        tdc = 720.0 * np.arange(-2, int(fine_deg[-1] / 720) + 2) + tdcs[c] + phase_deg
        bdc = tdc - 180.0  # intake BDC before each firing TDC
        inside = (at(bdc - 2.5) >= 0) & (at(bdc + 2.5) < len(fine_deg))
        if man is not None:
            ib = at(bdc[inside])[:, None] + np.arange(-25, 26)
            knot = np.mean(p[man][ib] - p[col][ib], axis=1)
        else:  # polytropic: p + dp = C V^-n over -100..-30 deg of the compression that follows the knot
            inside = (at(tdc - 100) >= 0) & (at(tdc - 30) < len(fine_deg))
            comp_rows = p[col][at(tdc[inside])[:, None] + span[None, comp]]
            m = np.column_stack([vol[comp] ** -N_COMPRESSION, -np.ones(comp.sum())])
            knot = (np.linalg.pinv(m) @ comp_rows.T)[1]
        p_peg = p[col] + np.interp(fine_deg, bdc[inside], knot)
        tdc = tdc[(at(tdc - 360) >= 0) & (at(tdc + 360) < len(fine_deg))
                  & (tdc - 360 >= bdc[inside][0]) & (tdc + 540 <= bdc[inside][-1] + 720)]
        for b in bad_rev_deg:  # a cycle touching an unusable revolution is left out
            tdc = tdc[(tdc + 360 < b) | (tdc - 360 > b + 360)]
        rows = p_peg[at(tdc)[:, None] + span[None, :]]
        # Pmax: least-squares quartic over +-8 deg around the highest sample in -90..120 deg
        top = np.flatnonzero(pk)[0] + np.argmax(rows[:, pk], axis=1)
        win = rows[np.arange(len(rows))[:, None], top[:, None] + np.arange(-half, half + 1)]
        curve = (fit @ win.T).T @ vs_poly.T
        j = np.argmax(curve, axis=1)
        pmax = curve[np.arange(len(rows)), j]
        theta_pmax = local_deg[top] + xs[j]
        imep = rows @ w_imep
        # apparent heat release and its 10/50/90 % crossings
        pr, vr = rows[:, hr] * 1e5, vol[hr]
        dq = N_HEAT / (N_HEAT - 1) * 0.5 * (pr[:, 1:] + pr[:, :-1]) * np.diff(vr) \
            + 1 / (N_HEAT - 1) * 0.5 * (vr[1:] + vr[:-1]) * np.diff(pr, axis=1)
        q = np.concatenate([np.zeros((len(rows), 1)), np.cumsum(dq, axis=1)], axis=1)
        mfb = {}
        for f in (0.1, 0.5, 0.9):
            target = f * q[:, -1:]
            i = np.clip(np.argmax(q >= target, axis=1), 1, q.shape[1] - 1)
            r = np.arange(len(rows))
            frac = (target[:, 0] - q[r, i - 1]) / (q[r, i] - q[r, i - 1])
            mfb[f] = local_deg[hr][i - 1] + frac * FINE_STEP_DEG
        out["cycles"][c + 1] = {"firing_tdc_deg": tdc, "pmax_bar": pmax, "theta_pmax_deg": theta_pmax,
                                "imep_net_bar": imep, "mfb10_deg": mfb[0.1], "mfb50_deg": mfb[0.5],
                                "mfb90_deg": mfb[0.9]}
    return out


def crankpress_process(blocks, cfg) -> list:
    return list(P.run(coalesce(blocks, COALESCE_S), cfg))


def crankpress_read_and_process(path, cfg) -> int:
    """Read + process as `crankpress process` does (:func:`raw_runs`: the reader thread beside the chain)."""
    return sum(1 for _ in P.run(raw_runs(open_recording(path), RAW_TOPICS), cfg))


def agreement(peer: dict, derived: list) -> dict:
    """Median absolute differences of the matching cylinder cycles, and how many matched."""
    kin = [k for k in derived if isinstance(k, Kinematics)]
    frame_deg = kin[0].frame_offset_deg if kin else 0.0  # crankpress's cycle angles: trigger frame + this
    ref = {(m.cylinder, round(m.firing_tdc_deg - frame_deg, 3)): m for m in derived if isinstance(m, CycleMetrics)}
    diffs = {k: [] for k in ("pmax_bar", "theta_pmax_deg", "imep_net_bar", "mfb50_deg")}
    for cyl, c in peer["cycles"].items():
        for i, tdc in enumerate(c["firing_tdc_deg"]):
            m = ref.get((cyl, round(float(tdc), 3)))
            if m is None:
                continue
            for key in diffs:
                diffs[key].append(abs(c[key][i] - getattr(m, key)))
    speed = []  # the order-filtered speed, relative, at the grid angles both have
    for k in kin:
        i = np.searchsorted(peer["theta_deg"], k.first_index * k.step_deg)
        n = min(len(k.omega_rad_s), len(peer["theta_deg"]) - i)
        if n > 0 and peer["theta_deg"][i] == k.first_index * k.step_deg:
            speed.append(np.abs(peer["omega_rad_s"][i:i + n] / k.omega_rad_s[:n] - 1.0))
    n_peer = sum(len(c["firing_tdc_deg"]) for c in peer["cycles"].values())
    pmax_ref = statistics.median(m.pmax_bar for m in ref.values()) if ref else float("nan")
    imep_ref = statistics.median(m.imep_net_bar for m in ref.values()) if ref else float("nan")
    med = {k: statistics.median(v) if v else float("nan") for k, v in diffs.items()}
    return {"matched": len(diffs["pmax_bar"]), "peer": n_peer, "crankpress": len(ref),
            "speed_rel": float(np.median(np.concatenate(speed))) if speed else float("nan"),
            "pmax_ref_bar": pmax_ref, "imep_ref_bar": imep_ref, **med}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=5, help="repetitions; the median is reported")
    ap.add_argument("--cycles", type=int, default=400, help="engine cycles of the generated recording")
    ap.add_argument("--engine", default="default", help="simulated engine of core/cli/study.py SIM_ENGINES")
    ap.add_argument("--cylinders", type=int, choices=[3, 4], default=3,
                    help="cylinders of the simulated engine (4: in-line, firing order 1-3-4-2)")
    ap.add_argument("--recording", type=Path, help="a raw encoder recording of your own instead")
    ap.add_argument("--encoder", type=Path, help="its encoder calibration (JSON); none: nominal marks")
    ap.add_argument("--pegging", default="auto", choices=["auto", "manifold", "polytropic"],
                    help="pegging of both (auto: crankpress's choice for the recording)")
    args = ap.parse_args()

    with tempfile.TemporaryDirectory() as tmp:
        if args.recording is None:
            from crankpress.acquire.capture import record
            from crankpress.acquire.sim.testbed import SimTestBed
            from crankpress.cli.study import sim_config

            sim = sim_config(args.engine)
            if args.cylinders == 4:
                sim = sim.replace(engine={"n_cylinders": 4, "firing_tdc_deg": (0.0, 540.0, 180.0, 360.0)},
                                  adc={"channels": ("p_cyl1", "p_cyl2", "p_cyl3", "p_cyl4", "p_man")})
            coast = SimTestBed(config=sim, mode="coast_down").blocks()
            cal = calibrate_from_blocks([b for b in coast if isinstance(b, CounterBlock)])
            path = Path(tmp) / "peer.mcap"
            record(SimTestBed(config=sim, cycles=args.cycles, seed=0), path, progress=False)
        else:
            path = args.recording
            cal = EncoderCalibration.load(args.encoder) if args.encoder else None
        rec = open_recording(path)
        cfg = P.PipelineConfig.for_recording(read_info(path), calibration=cal,
                                             pegging_method=args.pegging)
        arrays = read_arrays(path)
        ppr = 360
        mark_deg = cal.mark_deg if cal is not None else np.arange(ppr, dtype=np.float64)
        kw = {"trigger_raw": cfg.counters.trigger_raw, "mark_deg": mark_deg, "geometry": cfg.geometry,
              "tdc_offset_deg": cfg.tdc_offset_deg, "cylinder_tdc_offset_deg": cfg.cylinder_tdc_offset_deg,
              "pegging": cfg.pegging_method}
        blocks = [b for _topic, _t, b in rec.iter_messages(RAW_TOPICS)]
        duration_s = arrays["codes"].shape[0] / arrays["sample_rate_hz"]

        peer = peer_process(arrays, **kw)  # warm-up: numba kernels, caches
        derived = crankpress_process(blocks, cfg)
        crankpress_read_and_process(path, cfg)
        fns = [lambda: peer_process(arrays, **kw), lambda: crankpress_process(blocks, cfg),
               lambda: crankpress_read_and_process(path, cfg), lambda: read_arrays(path)]
        times: list[list[float]] = [[], [], [], []]
        for _ in range(args.repeat):
            for fn, acc in zip(fns, times):
                t1 = time.perf_counter()
                fn()
                acc.append(time.perf_counter() - t1)
        t_peer, t_mem, t_file, t_read = (statistics.median(t) for t in times)
        r_mem = statistics.median(b / a for a, b in zip(times[0], times[1]))
        r_file = statistics.median(c / a for a, c in zip(times[0], times[2]))
        agree = agreement(peer, derived)

    what = path.name if args.recording else f"engine {args.engine}, {args.cycles} cycles"
    print(f"recording: {what}, "
          f"{duration_s:.2f} s of data, {len(blocks)} raw blocks, {cfg.geometry.n_cylinders} cylinders, "
          f"pegging {cfg.pegging_method}")
    print(f"peer reading (crankpress's reader into whole arrays): {t_read:7.3f} s")
    print(f"(a) peer processing (NumPy/SciPy, whole arrays):    {t_peer:7.3f} s")
    print(f"(b) crankpress processing, blocks in memory:        {t_mem:7.3f} s")
    print(f"(c) crankpress read + process from the file:        {t_file:7.3f} s")
    print(f"(b)/(a), median of {args.repeat} runs: {r_mem:5.2f}   acceptance <= 0.8: "
          f"{'met' if r_mem <= 0.8 else 'NOT met'}")
    print(f"(c)/(a), median of {args.repeat} runs: {r_file:5.2f}   acceptance <= 1.5: "
          f"{'met' if r_file <= 1.5 else 'NOT met'}")
    print(f"agreement: {agree['matched']} cylinder cycles matched (peer {agree['peer']}, crankpress "
          f"{agree['crankpress']}); median |difference|: Pmax {agree['pmax_bar']:.4f} bar "
          f"(of {agree['pmax_ref_bar']:.2f}), angle of Pmax {agree['theta_pmax_deg']:.3f} deg, "
          f"net IMEP {agree['imep_net_bar']:.4f} bar (of {agree['imep_ref_bar']:.3f}), "
          f"MFB50 {agree['mfb50_deg']:.3f} deg; filtered crank speed {agree['speed_rel']:.1e} (relative)")


if __name__ == "__main__":
    main()
