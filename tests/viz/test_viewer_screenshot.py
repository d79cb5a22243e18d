"""viz: the viewer opens where the data is. `crankpress view FILE -o FILE.rrd`, then `rerun FILE.rrd`
under a virtual display (Xvfb) with ``--screenshot-to``: the pressure panels hold traces.

A viewer opens a .rrd file with its time cursor at the start of the crank-angle timeline; the trace
panels must then show the first complete cycle (docs/viewer.md, "Where the viewer opens"). The panels
are found by the blueprint's fixed shares (columns 1 : 1.2 : 1, the pressure column in the middle,
halved when the model is shown); they must hold the traces' colours, and the pressure trace more than
one firing (a window of a few degrees, stretched over the panel, shows none). Skipped where Xvfb or
the viewer cannot run.
"""

import contextlib
import os
import select
import shutil
import socket
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
from helpers.processes import stop_group

from crankpress.acquire.capture import record
from crankpress.acquire.sim.testbed import SimTestBed
from crankpress.cli import main
from crankpress.viz.blueprint import CYLINDER_COLORS, MERGED_COLOR, PREDICTED_COLOR, TARGET_COLOR
from crankpress.viz.stream import port_open, rerun_executable

Image = pytest.importorskip("PIL.Image")  # pillow comes with matplotlib (the plot extra)

pytestmark = pytest.mark.slow

WINDOW = "1280x720"
#: The pressure column inside the "Engine" tab, as fractions of the screenshot (x0, x1, y0, y1): the
#: middle of the column shares 1 : 1.2 : 1 (x 0.3125..0.6875) right of the legend (bottom left of
#: each panel), and the panel rows between the tab bar and the time panel (y 0.12..0.74).
PRESSURE_ALONE = (0.40, 0.67, 0.15, 0.70)
PRESSURE_ABOVE_MODEL = (0.40, 0.67, 0.15, 0.40)
MODEL_BELOW_PRESSURE = (0.40, 0.67, 0.47, 0.70)
#: Pixels of one trace colour a panel with that trace in view holds at least in those boxes (a
#: cylinder's low-pressure line over a cycle about 350-1100, a peak trace thousands; an empty panel none).
MIN_TRACE_PIXELS = 150
#: The same column in a headless viewer's 1920x1080 screenshot (smaller tab and time panels: y 0.09..0.86),
#: and its "Crank speed" panel (top of the left column, x 0..0.3125).
LIVE_PRESSURE = (0.40, 0.67, 0.12, 0.84)
SPEED = (0.02, 0.3125, 0.15, 0.40)


def colour_pixels(image: np.ndarray, box: tuple, colour: tuple, tolerance: int = 60) -> int:
    """How many pixels in ``box`` (fractions x0, x1, y0, y1) lie within ``tolerance`` (sum of |dRGB|) of ``colour``."""
    h, w, _ = image.shape
    x0, x1, y0, y1 = box
    region = image[int(y0 * h):int(y1 * h), int(x0 * w):int(x1 * w)].astype(int)
    return int((np.abs(region - np.array(colour)).sum(axis=-1) < tolerance).sum())


def trace_peaks(image: np.ndarray, box: tuple, colour: tuple, *, tolerance: int = 60, top: float = 0.3,
                gap_px: int = 8) -> int:
    """How many separate runs of columns in ``box`` have ``colour`` in the top ``top`` of the box: the peaks
    of a pressure trace that reach near the top of its (autoscaled) panel."""
    h, w, _ = image.shape
    x0, x1, y0, y1 = box
    region = image[int(y0 * h):int(y1 * h), int(x0 * w):int(x1 * w)].astype(int)
    hit = np.abs(region - np.array(colour)).sum(axis=-1) < tolerance
    columns = np.flatnonzero(hit[:int(top * hit.shape[0])].any(axis=0))
    return 0 if columns.size == 0 else int(1 + (np.diff(columns) > gap_px).sum())


def cursor_columns(image: np.ndarray, box: tuple) -> np.ndarray:
    """x (fraction of the image) of the columns in ``box`` that are grey over 80 % of its height: the time cursor."""
    h, w, _ = image.shape
    x0, x1, y0, y1 = box
    region = image[int(y0 * h):int(y1 * h), int(x0 * w):int(x1 * w)].astype(int)
    grey = (region.min(axis=-1) > 120) & (np.ptp(region, axis=-1) < 20)
    return (np.flatnonzero(grey.mean(axis=0) > 0.8) + int(x0 * w)) / w


@pytest.fixture(scope="module")
def display(tmp_path_factory):
    """A private Xvfb and the environment for a viewer on it (own runtime, config and data homes)."""
    xvfb = shutil.which("Xvfb")
    if xvfb is None:
        pytest.skip("Xvfb is not installed (apt-get install xvfb mesa-vulkan-drivers)")
    if rerun_executable() is None:
        pytest.skip("the `rerun` viewer binary was not found")
    home = tmp_path_factory.mktemp("display")
    log = open(home / "xvfb.log", "wb")
    # Xvfb picks a free display number itself and writes it to the pipe once it accepts clients
    # (two test workers, or another user's Xvfb, never race for the same number)
    read_fd, write_fd = os.pipe()
    proc = subprocess.Popen([xvfb, "-displayfd", str(write_fd), "-screen", "0", "1280x720x24", "-nolisten", "tcp"],
                            stdin=subprocess.DEVNULL, stdout=log, stderr=log, start_new_session=True,
                            pass_fds=(write_fd,))
    os.close(write_fd)
    try:
        with os.fdopen(read_fd, "rb") as pipe:
            ready, _, _ = select.select([pipe], [], [], 15)
            number = pipe.readline().strip() if ready else b""
        if not number.isdigit():
            pytest.skip(f"Xvfb did not start: {(home / 'xvfb.log').read_text(errors='replace')[-300:]}")
        n = int(number)
        runtime = home / "runtime"
        runtime.mkdir(mode=0o700)
        env = {k: v for k, v in os.environ.items() if k not in ("WAYLAND_DISPLAY",)}
        # RUST_LOG=error: the viewer shows its warnings and infos as toasts over the top-right views
        # (in a container, on a software rasteriser); they would hide the panels the tests look at
        env.update(DISPLAY=f":{n}", XDG_RUNTIME_DIR=str(runtime), XDG_CONFIG_HOME=str(home / "config"),
                   XDG_DATA_HOME=str(home / "data"), XDG_CACHE_HOME=str(home / "cache"), RUST_LOG="error")
        yield env
    finally:
        stop_group(proc)
        log.close()


def screenshot(env: dict, rrd: Path, png: Path) -> np.ndarray:
    """``rerun --window-size 1280x720 --screenshot-to PNG RRD`` on the virtual display, as RGB."""
    try:
        res = subprocess.run([rerun_executable(), "--window-size", WINDOW, "--screenshot-to", str(png), str(rrd)],
                             env=env, stdin=subprocess.DEVNULL, capture_output=True, text=True, timeout=240)
    except subprocess.TimeoutExpired:
        pytest.skip("the viewer took over 240 s to take a screenshot here")
    if res.returncode != 0 or not png.exists():
        last = (res.stderr.strip().splitlines() or ["(no output)"])[-1]
        pytest.skip(f"the viewer cannot run on this display (status {res.returncode}): {last[-300:]}")
    return np.asarray(Image.open(png).convert("RGB"))


@pytest.fixture(scope="module")
def processed(tmp_path_factory):
    """A processed 1000 rpm 10 Nm run (3 cylinders, encoder) and a small model trained on it: the
    network alone (``--prior none``), whose trace differs from the target's (the lagged inverse on
    the synthesised acceleration would lie on it, hiding it in the screenshot)."""
    d = tmp_path_factory.mktemp("shots")
    record(SimTestBed(speed_rpm=1000, load_nm=10, cycles=24, seed=3), d / "run.mcap", progress=False)
    assert main(["process", str(d / "run.mcap"), "-o", str(d / "p.mcap"), "-q"]) == 0
    assert main(["train", str(d / "p.mcap"), "-o", str(d / "m"), "--epochs", "2", "--train-cycles", "10",
                 "--schedule", "repeat", "--val-cycles", "5", "--gap", "0", "--inputs", "alpha_synth",
                 "--no-baselines", "--prior", "none", "-q"]) == 0
    return d


def test_processed_file_with_model_opens_on_traces(display, processed, tmp_path):
    rrd = tmp_path / "view.rrd"
    assert main(["view", str(processed / "p.mcap"), "--model", str(processed / "m.json"), "-o", str(rrd)]) == 0
    image = screenshot(display, rrd, tmp_path / "view.png")
    pressure = [colour_pixels(image, PRESSURE_ABOVE_MODEL, c) for c in CYLINDER_COLORS[:3]]
    model = [colour_pixels(image, MODEL_BELOW_PRESSURE, c) for c in (TARGET_COLOR, PREDICTED_COLOR)]
    assert min(pressure) >= MIN_TRACE_PIXELS, f"'Cylinder pressures' cylinders 1-3: {pressure} pixels"
    assert trace_peaks(image, PRESSURE_ALONE, MERGED_COLOR) >= 2
    assert trace_peaks(image, PRESSURE_ABOVE_MODEL, MERGED_COLOR) >= 2  # firings of the merged trace
    assert min(model) >= MIN_TRACE_PIXELS, f"'Target vs reconstructed' target, reconstructed: {model} pixels"
    assert trace_peaks(image, MODEL_BELOW_PRESSURE, PREDICTED_COLOR) >= 2


#: The "Combustion" tab (columns 1.2 : 1.2 : 1): the p-V view, the heat-release panel (top of the middle
#: column, right of its legend) and the Pmax scatter (top of the right column).
PV_BOX = (0.02, 0.34, 0.14, 0.74)
HEAT_BOX = (0.45, 0.70, 0.13, 0.30)
PMAX_SCATTER_BOX = (0.71, 0.99, 0.13, 0.41)


def test_combustion_tab_shows_pv_heat_release_and_scatter(display, processed, tmp_path):
    rrd = tmp_path / "combustion.rrd"
    assert main(["view", str(processed / "p.mcap"), "--tab", "combustion", "-o", str(rrd)]) == 0
    image = screenshot(display, rrd, tmp_path / "combustion.png")
    pv = [colour_pixels(image, PV_BOX, c) for c in CYLINDER_COLORS[:3]]
    heat = [colour_pixels(image, HEAT_BOX, c) for c in CYLINDER_COLORS[:3]]
    scatter = [colour_pixels(image, PMAX_SCATTER_BOX, c) for c in CYLINDER_COLORS[:3]]
    assert sum(pv) >= MIN_TRACE_PIXELS, f"p-V loops of cylinders 1-3: {pv} pixels"
    assert sum(heat) >= MIN_TRACE_PIXELS, f"heat release of cylinders 1-3: {heat} pixels"
    assert min(scatter) >= 100, f"Pmax scatter points of cylinders 1-3: {scatter} pixels"  # every cycle's


def test_predicted_file_opens_on_traces(display, processed, tmp_path):
    pred = tmp_path / "pred.mcap"
    assert main(["predict", "--model", str(processed / "m.json"), str(processed / "p.mcap"), "-o", str(pred)]) == 0
    rrd = tmp_path / "pred.rrd"
    assert main(["view", str(pred), "-o", str(rrd)]) == 0
    image = screenshot(display, rrd, tmp_path / "pred.png")
    merged = colour_pixels(image, PRESSURE_ALONE, MERGED_COLOR)
    assert merged >= MIN_TRACE_PIXELS, f"'Cylinder pressures' of a predicted file: {merged} pixels of the trace"
    assert trace_peaks(image, PRESSURE_ALONE, MERGED_COLOR) >= 2  # not a few degrees stretched over the panel


def test_four_cylinder_tooth_wheel_opens_on_traces(display, tmp_path):
    """A 36-2-1 tooth wheel on a four-cylinder engine at 1500 rpm: another start of the data, another cycle."""
    bed = tmp_path / "bed.toml"
    assert main(["sim-config", "-o", str(bed)]) == 0
    text = bed.read_text()
    assert "n_cylinders = 3\n" in text and "firing_tdc_deg = [0.0, 240.0, 480.0]\n" in text
    bed.write_text(text.replace("n_cylinders = 3\n", "n_cylinders = 4\n")
                   .replace("firing_tdc_deg = [0.0, 240.0, 480.0]\n", "firing_tdc_deg = [0.0, 540.0, 180.0, 360.0]\n"))
    raw, proc, rrd = tmp_path / "teeth.mcap", tmp_path / "teeth_p.mcap", tmp_path / "teeth.rrd"
    assert main(["record", "--source", "sim-teeth", "--config", str(bed), "--rpm", "1500", "--load", "12",
                 "--cycles", "10", "-o", str(raw), "-q"]) == 0
    assert main(["process", str(raw), "-o", str(proc), "-q"]) == 0
    assert main(["view", str(proc), "-o", str(rrd)]) == 0
    image = screenshot(display, rrd, tmp_path / "teeth.png")
    pressure = [colour_pixels(image, PRESSURE_ALONE, c) for c in CYLINDER_COLORS[:3]]  # p_cyl1..3 indicated
    assert min(pressure) >= MIN_TRACE_PIXELS, f"'Cylinder pressures' cylinders 1-3: {pressure} pixels"
    assert trace_peaks(image, PRESSURE_ALONE, MERGED_COLOR) >= 2


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def headless_viewer(home: Path):
    """``rerun --headless`` (a viewer without a window that takes viewer commands) on 127.0.0.1; yields its URL."""
    port = _free_port()
    runtime = home / "runtime"
    runtime.mkdir(mode=0o700)
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    env.update(XDG_RUNTIME_DIR=str(runtime), XDG_CONFIG_HOME=str(home / "config"), XDG_DATA_HOME=str(home / "data"))
    log = open(home / "viewer.log", "wb")
    proc = subprocess.Popen([rerun_executable(), "--headless", "--bind", "127.0.0.1", "--port", str(port)],
                            env=env, stdin=subprocess.DEVNULL, stdout=log, stderr=log, start_new_session=True)
    try:
        deadline = time.monotonic() + 30
        while not port_open("127.0.0.1", port, timeout_s=0.2):
            if proc.poll() is not None or time.monotonic() > deadline:
                said = (home / "viewer.log").read_text(errors="replace")[-300:]
                pytest.skip(f"the headless viewer did not start: {said}")
            time.sleep(0.2)
        time.sleep(1.0)  # without a render context (no GPU, no Xvfb) it panics at its first frame, after listening
        if proc.poll() is not None:
            said = (home / "viewer.log").read_text(errors="replace")
            reason = "Failed to get render context" if "render context" in said else said[-300:]
            pytest.skip(f"the headless viewer exited after it started: {reason}")
        yield f"rerun+http://127.0.0.1:{port}/proxy"
    finally:
        stop_group(proc)
        log.close()


def test_live_viewer_is_put_on_the_first_complete_cycle(processed, tmp_path):
    """`crankpress view` into a running viewer: the time cursor is put on the first complete cycle, paused."""
    import rerun as rr

    from crankpress.cli.viewer import view_recording
    from crankpress.viz.stream import ViewerSpec

    if rerun_executable() is None:
        pytest.skip("the `rerun` viewer binary was not found")
    with headless_viewer(tmp_path) as url:
        summary = view_recording(processed / "p.mcap", ViewerSpec("connect", url))
        assert summary.viewer_errors == [] and summary.notes == []  # the viewer took the follow and the seek
        png = tmp_path / "live.png"
        client = rr.Viewer.connect(url)
        deadline = time.monotonic() + 30
        while client.get_state().loading and time.monotonic() < deadline:
            time.sleep(0.2)
        time.sleep(3.0)  # the panels' axes settle (they animate to the new range)
        try:
            client.save_screenshot(str(png))
        except Exception as exc:
            pytest.skip(f"the headless viewer cannot take a screenshot here: {exc}")
    image = np.asarray(Image.open(png).convert("RGB"))
    pressure = [colour_pixels(image, LIVE_PRESSURE, c) for c in CYLINDER_COLORS[:3]]
    assert min(pressure) >= MIN_TRACE_PIXELS, f"'Cylinder pressures' cylinders 1-3: {pressure} pixels"
    assert trace_peaks(image, LIVE_PRESSURE, MERGED_COLOR) >= 2
    # the cursor stands on the first cycle's start (600 deg), a fifth into the speed panel's data
    # (362..1558 deg), not at the newest data on its right edge (x 0.31)
    cursor = cursor_columns(image, SPEED)
    assert cursor.size and cursor.max() < 0.6 * SPEED[1], f"time cursor at x {cursor} (speed panel 0..{SPEED[1]})"
