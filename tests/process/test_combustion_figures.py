"""The combustion figures of the metrics kernel against analytic traces: heat release of a Wiebe
burn, polytropic indices of ``p V^n = C``, the pressure rise rate; and the combustion class on the
simulator's misfires and partial burns."""

import functools

import numpy as np
import pytest

from crankpress.engine import EngineGeometry
from crankpress.process.metrics import FIGURES, grid_metrics

STEP_DEG = 0.1
THETA = -360.0 + STEP_DEG * np.arange(int(720 / STEP_DEG) + 1)
GEOMETRIES = {"default": EngineGeometry(),
              "large bore": EngineGeometry(bore_m=0.13, stroke_m=0.15, conrod_m=0.25, compression_ratio=17.0)}


def col(fig, name):
    return fig[..., FIGURES.index(name)]


def wiebe_trace(geometry, heat_j, soc_deg=-15.0, duration_deg=50.0, n=1.30, p_ivc_bar=1.0, a=6.9, m=2.0):
    """Pressure (bar) of a single-zone closed cycle with a Wiebe burn of ``heat_j`` on the engine's
    volume: ``d(p V^n) = (n - 1) V^(n-1) dQ`` with the burn rate in closed form, integrated by Simpson's
    rule on a grid 100 times finer than the kernel's; and dp/dtheta (bar/deg) at every angle."""
    fine = 100
    th = THETA[0] + STEP_DEG / fine * np.arange((THETA.shape[0] - 1) * fine + 1)
    u = np.clip((th - soc_deg) / duration_deg, 0.0, 1.0)
    dq_deg = heat_j * a * (m + 1) / duration_deg * u ** m * np.exp(-a * u ** (m + 1)) * (u < 1.0)
    f = (n - 1.0) * geometry.cylinder_volume_m3(th) ** (n - 1.0) * dq_deg
    h = STEP_DEG / fine  # Simpson over each kernel step (an even number of fine intervals)
    seg = f[:-1].reshape(-1, fine)
    ends = np.append(seg[1:, 0], f[-1])
    simpson = h / 3.0 * (seg[:, 0] + ends + 4.0 * seg[:, 1::2].sum(axis=1) + 2.0 * seg[:, 2::2].sum(axis=1))
    cum = np.concatenate(([0.0], np.cumsum(simpson)))
    v = geometry.cylinder_volume_m3(THETA)
    v_ivc = float(geometry.cylinder_volume_m3(np.array([-140.0]))[0])
    p = (p_ivc_bar * 1e5 * v_ivc ** n + cum) / v ** n / 1e5
    dv = geometry.dvolume_dtheta_m3_per_rad(THETA) * np.pi / 180.0
    dpdt = ((n - 1.0) * dq_deg[::fine] - n * p * 1e5 * dv) / v / 1e5
    return p, dpdt


@pytest.mark.parametrize("name", list(GEOMETRIES))
def test_net_heat_release_of_a_wiebe_burn_is_its_heat_within_1_percent(name):
    geometry = GEOMETRIES[name]
    heat_j = 350.0 if name == "default" else 2500.0
    p, _ = wiebe_trace(geometry, heat_j)
    fig = grid_metrics(THETA[0], STEP_DEG, p[None, :], geometry, speed_rpm=2000.0)[0]
    released = heat_j * (1.0 - np.exp(-6.9))  # the Wiebe burn's total: x_b(1) = 1 - exp(-a)
    assert col(fig, "heat_net_j") == pytest.approx(heat_j, rel=0.01)
    assert col(fig, "heat_net_j") == pytest.approx(released, rel=1e-4)  # (the trapezoids' error: far inside)
    # the burn's own fractions of its total: x_b = 1 - exp(-a u^(m+1)) at 5, 10 and 90 % of x_b(1)
    u = lambda x: (-np.log(1.0 - x * (1.0 - np.exp(-6.9))) / 6.9) ** (1.0 / 3.0)  # noqa: E731
    for field, x in (("mfb05_deg", 0.05), ("mfb10_deg", 0.10), ("mfb90_deg", 0.90)):
        assert col(fig, field) == pytest.approx(-15.0 + 50.0 * u(x), abs=0.02), field
    assert col(fig, "burn_0_10_deg") == pytest.approx(50.0 * (u(0.10) - u(0.05)), abs=0.03)
    assert col(fig, "burn_10_90_deg") == pytest.approx(50.0 * (u(0.90) - u(0.10)), abs=0.03)
    # no heat transfer in the trace: the gross heat release adds Woschni's wall heat (positive, not more
    # than the burn itself), and the class is a normal burn whatever the recording
    wall = col(fig, "heat_gross_j") - col(fig, "heat_net_j")
    assert 0.02 * heat_j < wall < heat_j
    assert col(fig, "combustion") == 1


def test_gross_heat_release_needs_the_speed_and_falls_with_it():
    """Woschni's wall heat per cycle: h ~ w^0.8 over a time ~ 1 / N, with w = C1 S_p (~ N) + the
    combustion's term (independent of N): between N^-0.2 and N^-1; without a speed there is no gross
    figure (NaN), and the others stand."""
    geometry = GEOMETRIES["default"]
    p, _ = wiebe_trace(geometry, 350.0)
    rows = np.repeat(p[None, :], 3, axis=0)
    fig = grid_metrics(THETA[0], STEP_DEG, rows, geometry, speed_rpm=np.array([1000.0, 3000.0, np.nan]))
    wall = col(fig, "heat_gross_j") - col(fig, "heat_net_j")
    assert wall[0] > wall[1] > 0.0
    assert 3.0 ** 0.2 < wall[0] / wall[1] < 3.0
    assert np.isnan(wall[2]) and col(fig, "heat_net_j")[2] == col(fig, "heat_net_j")[0]


@pytest.mark.parametrize("n", [1.25, 1.32, 1.37])
def test_polytropic_indices_of_an_ideal_polytropic_trace(n):
    geometry = GEOMETRIES["default"]
    p = 1.0 * (float(geometry.cylinder_volume_m3(np.array([-180.0]))[0]) / geometry.cylinder_volume_m3(THETA)) ** n
    fig = grid_metrics(THETA[0], STEP_DEG, p[None, :], geometry)[0]
    assert abs(col(fig, "n_compression") - n) < 0.01 and abs(col(fig, "n_expansion") - n) < 0.01
    assert abs(col(fig, "n_compression") - n) < 1e-9  # a line in log-log: exact
    # with 0.02 bar of noise on every point (1 bar at BDC): the fit still within 0.01
    rng = np.random.default_rng(3)
    noisy = p[None, :] + rng.normal(0.0, 0.02, (20, p.shape[0]))
    fig = grid_metrics(THETA[0], STEP_DEG, noisy, geometry)
    assert np.abs(col(fig, "n_compression") - n).max() < 0.01
    assert np.abs(col(fig, "n_expansion") - n).max() < 0.01
    assert np.isnan(col(grid_metrics(THETA[0], STEP_DEG, p[None, :] - 2.0, geometry)[0], "n_compression"))


def test_max_dpdtheta_and_its_angle_against_the_analytic_rate():
    geometry = GEOMETRIES["default"]
    p, dpdt = wiebe_trace(geometry, 400.0, soc_deg=-10.0, duration_deg=35.0)
    sel = (THETA >= -60.0) & (THETA <= 90.0)
    true_max, true_theta = dpdt[sel].max(), THETA[sel][np.argmax(dpdt[sel])]
    fig = grid_metrics(THETA[0], STEP_DEG, p[None, :], geometry)[0]
    assert col(fig, "dpdtheta_max_bar_deg") == pytest.approx(true_max, rel=0.005)
    assert abs(col(fig, "theta_dpdtheta_max_deg") - true_theta) < 0.15
    # noise of 0.05 bar on every 0.1 deg point: the +-1 deg line keeps the figure within 4 % (the largest
    # of many noisy slopes is biased up by ~3 sigma of 0.018 bar/deg) and 1 deg; the central difference
    # of neighbours scatters by 0.35 bar/deg (tens of %)
    rng = np.random.default_rng(5)
    noise = rng.normal(0.0, 0.05, (30, p.shape[0]))
    fig = grid_metrics(THETA[0], STEP_DEG, p[None, :] + noise, geometry)
    assert np.abs(col(fig, "dpdtheta_max_bar_deg") / true_max - 1.0).max() < 0.04
    assert np.abs(col(fig, "theta_dpdtheta_max_deg") - true_theta).max() < 1.0  # (a broad maximum)
    central = np.gradient(p[None, :] + noise, STEP_DEG, axis=1)[:, sel].max(axis=1)
    assert np.abs(central / true_max - 1.0).max() > 0.1


def test_a_motored_trace_has_no_heat_and_is_a_misfire():
    geometry = GEOMETRIES["default"]
    p = (float(geometry.cylinder_volume_m3(np.array([-180.0]))[0]) / geometry.cylinder_volume_m3(THETA)) ** 1.30
    fig = grid_metrics(THETA[0], STEP_DEG, p[None, :], geometry, speed_rpm=1500.0)[0]
    assert abs(col(fig, "heat_net_j")) < 1e-3
    assert col(fig, "combustion") == 3  # MISFIRE
    assert col(fig, "heat_gross_j") > 0.0  # the compression's wall heat, returned on expansion only in part


def test_combustion_classes_against_the_cylinder_reference_and_across_calls():
    from crankpress.process.metrics import combustion_classes
    from crankpress.recording.blocks import CombustionClass as C

    k = FIGURES.index("heat_ratio")
    ratios = [20.0, 21.0, 15.0, 19.5, 20.5, 10.0, 0.2, 1.5, 20.0, 16.5, np.nan]
    fig = np.zeros((len(ratios), len(FIGURES)))
    fig[:, k] = ratios
    cls, ref = combustion_classes(fig, [1] * len(ratios))
    # the first cycle has no reference; up to four, the largest (15 < 0.8 x 20: partial); then their median
    # (10 < 0.8 x 20: partial; 0.2 < 0.5: misfire; 1.5 < 0.1 x 20: misfire; 16.5 > 0.8 x 20: normal); NaN: unknown
    assert cls.tolist() == [C.NORMAL, C.NORMAL, C.PARTIAL_BURN, C.NORMAL, C.NORMAL, C.PARTIAL_BURN, C.MISFIRE,
                            C.MISFIRE, C.NORMAL, C.NORMAL, C.UNKNOWN]
    for cut in range(1, len(ratios)):  # split into two calls: the same classes
        a, r = combustion_classes(fig[:cut], [1] * cut)
        b, _ = combustion_classes(fig[cut:], [1] * (len(ratios) - cut), r)
        assert np.concatenate([a, b]).tolist() == cls.tolist()
    assert dict(ref)[1] == (20.0, 21.0, 15.0, 19.5, 20.5, 10.0, 20.0, 16.5)  # the fired cycles, not misfires
    other, _ = combustion_classes(fig[5:6], [2], ref)  # another cylinder: its own reference
    assert other.tolist() == [C.NORMAL]


# -- the combustion class on the simulator's misfires and partial burns -------------------------

SCORED = {  # engine (core/cli/study.py SIM_ENGINES), speed, load, partial-burn share of the heat
    "default": ("default", 1500.0, 15.0, 0.5),
    "c, 3 cylinders": ("c", 1200.0, 8.0, 0.6),
}


@functools.cache
def _scored(case):
    """(truth class, class) of every cylinder cycle of a short recording with random misfires and partial
    burns; the truth: a misfire where the simulator released no heat, a partial burn below 3/4 of the
    cylinder's median heat."""
    from crankpress.acquire.sim.testbed import SimTestBed
    from crankpress.cli.study import sim_config
    from crankpress.process.pipeline import PipelineConfig, run
    from crankpress.recording import blocks as B
    from crankpress.recording.info import RecordingInfo

    engine, rpm, load, share = SCORED[case]
    cfg = sim_config(engine).replace(combustion={"misfire_probability": 0.08, "partial_burn_probability": 0.1,
                                                 "partial_burn_fraction": share})
    bed = SimTestBed(cfg, speed_rpm=rpm, load_nm=load, cycles=30, seed=11)
    blocks = list(bed.blocks())
    truth = {(b.cycle, b.cylinder): b.heat_j for b in blocks if isinstance(b, B.TruthCycle)}
    info = RecordingInfo.from_metadata(bed.metadata(), ["/raw/encoder/rev", "/raw/encoder/deg", "/raw/adc"])
    out = [b for b in run(iter(blocks), PipelineConfig.for_recording(info)) if isinstance(b, B.CycleMetrics)]
    median = {c: np.median([h for (_, cc), h in truth.items() if cc == c and h > 0]) for c in {c for _, c in truth}}
    return [(B.CombustionClass.MISFIRE if truth[m.cycle, m.cylinder] == 0 else B.CombustionClass.PARTIAL_BURN
             if truth[m.cycle, m.cylinder] < 0.75 * median[m.cylinder] else B.CombustionClass.NORMAL, m.combustion)
            for m in out]


@pytest.mark.slow
@pytest.mark.parametrize("case", list(SCORED))
def test_misfires_and_partial_burns_are_found_without_false_alarms(case):
    from crankpress.recording.blocks import CombustionClass as C

    pairs = _scored(case)
    truth = np.array([t for t, _ in pairs])
    got = np.array([g for _, g in pairs])
    assert (truth == C.MISFIRE).sum() >= 3 and (truth == C.PARTIAL_BURN).sum() >= 5
    assert (got[truth == C.MISFIRE] == C.MISFIRE).all()  # every misfire found
    # a partial burn in the first cycle of a cylinder has no reference: one may be missed
    assert (got[truth == C.PARTIAL_BURN] == C.PARTIAL_BURN).sum() >= (truth == C.PARTIAL_BURN).sum() - 1
    assert (got[truth == C.NORMAL] == C.NORMAL).all()  # no false alarm
    assert (got != C.UNKNOWN).all()


# -- COV and LNV over a recording: one rule -------------------------------------------------------


def test_cov_and_lnv_of_every_figure_by_one_rule():
    from crankpress.process.dataset import CycleSet
    from crankpress.process.metrics import figure_statistics
    from crankpress.process.offline import format_figures

    st = figure_statistics("imep_net_bar", [4.0, 5.0, 6.0, np.nan])
    assert (st.mean, st.n) == (5.0, 3)
    assert st.cov_pct == pytest.approx(100.0 * np.sqrt(2.0 / 3.0) / 5.0) and st.lnv_pct == pytest.approx(80.0)
    for position in ("theta_pmax_deg", "mfb50_deg", "theta_dpdtheta_max_deg"):  # an angle: std only
        st = figure_statistics(position, [4.0, 5.0, 6.0])
        assert np.isnan(st.cov_pct) and np.isnan(st.lnv_pct) and st.std == pytest.approx(np.sqrt(2.0 / 3.0))
    assert figure_statistics("burn_10_90_deg", [20.0, 30.0]).lnv_pct == pytest.approx(80.0)  # a duration
    assert np.isnan(figure_statistics("pmep_bar", [-0.2, -0.3]).cov_pct)  # a mean not > 0
    # the summary of `process` / `info` prints them by that rule
    (line,) = [s for s in format_figures([20.0, 21.0, 22.0], [4.0, 5.0, 6.0], [0, 0, 0]) if "IMEP" in s]
    assert "net IMEP 5.000 bar (COV 16.33 %, LNV 80.0 %)" in line
    lines = format_figures([20.0, 21.0, 22.0, 9.0], [4.0, 5.0, 6.0, -1.0], [0, 0, 0, 0], combustion=[1, 2, 1, 3])
    assert "  combustion: 1 misfire and 1 partial burn in 4 cylinder-cycles (from the heat release)" in lines
    assert not any("combustion" in s for s in format_figures([20.0], [4.0], [0], combustion=[1]))
    # a flagged cycle's class is counted and said to be flagged (a clipped trace reads as a partial burn)
    said = " ".join(format_figures([20.0, 21.0, 22.0, 9.0], [4.0, 5.0, 6.0, -1.0], [8, 0, 0, 0],
                                   combustion=[2, 2, 1, 3])).split()
    assert ("combustion: 1 misfire and 2 partial burns in 4 cylinder-cycles (from the heat release); 1 of them in "
            "flagged cylinder-cycles, whose heat release cannot be right either") in " ".join(said)
    said = " ".join(format_figures([9.0, 21.0], [4.0, 5.0], [8, 0], combustion=[2, 1])).split()
    assert ("combustion: 1 partial burn in 2 cylinder-cycles (from the heat release); all of them in flagged "
            "cylinder-cycles, whose heat release cannot be right either") in " ".join(said)
    knock = [(np.nan, 0.02), (12.5, 1.0), (np.nan, 0.03), (9.0, 3.0)]  # onset NaN: the cycle did not knock
    assert ("  knock: 2 of 4 cylinder-cycles knocked (MAPO median 2.00 bar, largest 3.00 bar)"
            in format_figures([20.0] * 4, [4.0] * 4, [0] * 4, knock=knock))
    assert not any("knock" in s for s in format_figures([20.0], [4.0], [0], knock=[(np.nan, 0.02)]))
    # and the dataset API, per cylinder and over all
    n, imep = 4, np.array([[4.0, 8.0], [5.0, 8.0], [6.0, 8.0], [5.0, np.nan]])
    cs = CycleSet(np.arange(n), *(np.zeros((n, 3)),) * 4, np.zeros((n, 3, 2)), {"imep_net_bar": imep},
                  cylinders=(1, 3))
    assert cs.statistics(1)["imep_net_bar"].lnv_pct == pytest.approx(80.0)
    assert cs.statistics(3)["imep_net_bar"].cov_pct == 0.0
    assert cs.statistics()["imep_net_bar"].n == 7


def test_the_summary_spreads_are_each_cylinders_own():
    """On several cylinders the summary's COV and LNV are each cylinder's over its own cycles: two
    cylinders 20 % apart in IMEP, each with a COV of 1.63 / 1.36 %, read a pooled COV of 9.3 % as if
    their combustion varied that much from cycle to cycle; one cycle per cylinder (a 2-cycle capture)
    has no spread at all, which the pooled figure (4.8 %) hid."""
    from crankpress.process.offline import format_figures

    imep = [4.9, 5.9, 5.0, 6.0, 5.1, 6.1]
    cyls = [1, 2, 1, 2, 1, 2]
    clipped = [(c, 0.0, 30.0) for c in cyls]
    (line,) = [x for x in format_figures([30.0, 32.0, 31.0, 33.0, 32.0, 34.0], imep, [0] * 6, clipped) if "IMEP" in x]
    text = " ".join(line.split())
    cov1, cov2 = (100 * np.std(imep[k::2]) / np.mean(imep[k::2]) for k in (0, 1))
    assert f"net IMEP 5.500 bar (per cylinder 5.000-6.000 bar, COV {cov2:.2f}-{cov1:.2f} % (largest: cylinder 1), " \
           f"LNV {100 * 4.9 / 5.0:.1f} %)" in text
    assert "COV 9." not in text and 100 * np.std(imep) / np.mean(imep) > 9.0  # the pooled figure it replaces
    (one,) = [x for x in format_figures([30.0, 32.0], [5.0, 6.0], [0, 0], [(1, 0.0, 30.0), (2, 0.0, 32.0)])
              if "IMEP" in x]
    assert "COV not a spread: one cycle has no spread (each cylinder)" in " ".join(one.split())
    # a cylinder with one unflagged cycle beside one with three: named, the other's COV kept
    (mixed,) = [x for x in format_figures([30.0, 31.0, 32.0, 33.0], [5.0, 5.1, 4.9, 6.0], [0] * 4,
                                          [(1, 0.0, 0.0)] * 3 + [(2, 0.0, 0.0)]) if "IMEP" in x]
    assert "COV not a spread on cylinder 2: one cycle has no spread" in " ".join(mixed.split())


# -- reconstructed pressure: the same kernel ------------------------------------------------------


@pytest.mark.slow
def test_a_reconstruction_gets_the_figures_of_the_measurement_by_the_same_kernel(tmp_path):
    """The model's figures of a reconstruction (``evaluate.cycle_figures``, what ``predict`` writes):
    given the measured merged trace itself, they are the processing's figures of the measured cycles
    (the low-passed 1 deg grid of the merged trace against the processing's fine 0.1 deg one: net heat
    within 1.7 %, the indices within 0.007, measured)."""
    from helpers.cli import processed_run

    from crankpress.model.evaluate import cycle_figures, split_cylinders
    from crankpress.model.workflow import cycle_theta0_deg
    from crankpress.process.dataset import load_cycles
    from crankpress.process.metrics import COMBUSTION_FIELDS

    cs = load_cycles(processed_run(tmp_path, cycles=12, seed=3, output="p.mcap") / "p.mcap")
    windows, _ = split_cylinders(cs.merged_bar, cycle_theta0_deg(cs), cs.step_deg, cs.firing_tdc_deg,
                                 cs.owner_window_deg)
    fig = cycle_figures(windows, cs.pressure_bar, cs.engine.corrected_geometry(), cycle_theta0_deg(cs), cs.step_deg,
                        cs.firing_tdc_deg, speed_rpm=np.nanmean(cs.omega_rad_s, axis=1) * 30.0 / np.pi)
    tol = {"heat_net_j": 0.03, "heat_gross_j": 0.03, "n_compression": 0.01, "n_expansion": 0.01,
           "dpdtheta_max_bar_deg": 0.1}
    for f in COMBUSTION_FIELDS:
        got, ref = fig[..., FIGURES.index(f)], cs.metrics[f]
        measured = np.isfinite(ref)  # (a cylinder cycle the processing skipped: NaN)
        assert np.isfinite(got).all() and measured.sum() >= 30, f
        got, ref = got[measured], ref[measured]
        if f in tol:
            assert np.abs(got / ref - 1.0).max() < tol[f], (f, np.abs(got / ref - 1.0).max())
        else:  # angles and durations, deg (the rise rate's maximum is broad: its angle moves most)
            bound = 3.0 if f == "theta_dpdtheta_max_deg" else 1.0
            assert np.abs(got - ref).max() < bound, (f, np.abs(got - ref).max())
