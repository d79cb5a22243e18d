"""The glitch filter: double edges and narrow pulses dropped and counted, on sampled signals and
on the transitions of an edge list; the cleaner-gap measure of the polarity choice."""

from __future__ import annotations

import numpy as np
import pytest

from crankpress.acquire.import_map import build_blocks, load_map
from crankpress.acquire.sampled_edges import GLITCH_US, drop_glitches, extract_edges, gap_quality
from crankpress.process.teeth import teeth_init, teeth_step
from crankpress.recording.blocks import Marker, ToothBlock

FS = 1e6


def _wheel(rpm=3000.0, revs=25, teeth=60, missing=2, ripple=0.03):
    """Rising and falling edge times of a teeth-missing wheel on a crank with a speed ripple."""
    pitch_s = 60.0 / rpm / teeth
    k = np.arange(teeth * revs)
    k = k[(k % teeth) < teeth - missing]
    phase = 2 * np.pi * k / (teeth / 2)  # a 2nd-order ripple
    rise = 2e-3 + k * pitch_s + ripple * pitch_s * np.sin(phase)
    return rise, rise + 0.5 * pitch_s


def _square(rise, fall, n):
    """A +-1 Hall signal sampled at FS: high from each rise to the next fall."""
    x = -np.ones(n)
    for a, b in zip(np.ceil(rise * FS).astype(int), np.ceil(fall * FS).astype(int)):
        x[a:b] = 1.0
    return x


def _sampled_blocks(x, tmp_path, extra=""):
    (tmp_path / "m.toml").write_text(f"[sampled.crank]\nchannel = \"x\"\nlow = -0.5\nhigh = 0.5\n{extra}")
    notes: list = []
    blocks = build_blocks(load_map(tmp_path / "m.toml"), lambda where, t: (x, {}, FS), block_s=0.05, notes=notes)
    return blocks, notes


def _valid(blocks):
    st, valid, total = None, 0, 0
    for b in blocks:
        if isinstance(b, ToothBlock):
            st = st or teeth_init(b.teeth, b.missing)
            st, revs = teeth_step(st, b)
            valid, total = valid + int(revs.valid.sum()), total + len(revs)
    return valid, total


def test_glitches_of_a_sampled_signal_are_dropped_and_counted(tmp_path):
    rise, fall = _wheel()
    n = int((fall[-1] + 2e-3) * FS)
    clean = _square(rise, fall, n)
    x = clean.copy()
    bounce = rise[7::50]  # a double edge: 2 us after the rising edge the signal drops for 3 us
    for t in bounce:
        i = int(np.ceil(t * FS)) + 2
        x[i:i + 3] = -1.0
    spikes = (fall[20::50] + rise[21::50][:fall[20::50].size]) / 2  # a 4 us spike in the middle of a gap between teeth
    for t in spikes:
        i = int(t * FS)
        x[i:i + 4] = 1.0
    blocks, notes = _sampled_blocks(x, tmp_path)
    marks = [b for b in blocks if isinstance(b, Marker)]
    assert len(marks) == bounce.size + spikes.size > 20 and all(m.kind == "glitch" for m in marks)
    assert notes == [f"sampled.crank: {len(marks)} glitches dropped (pulses or double edges narrower than "
                     f"glitch_us = {GLITCH_US:g} us)"]
    got = np.concatenate([b.ticks for b in blocks if isinstance(b, ToothBlock)]) / 80e6
    want = extract_edges(clean, FS, -0.5, 0.5)
    assert got.shape == want.shape and np.abs(got - want).max() < 1.001 / 80e6  # the clean signal's edges, to a tick
    valid, total = _valid(blocks)
    assert valid == total > 20
    blocks, notes = _sampled_blocks(x, tmp_path, "glitch_us = 0\nteeth = 60\nmissing = 2\n")
    assert not any(isinstance(b, Marker) for b in blocks) and notes == []
    valid, total = _valid(blocks)
    assert valid < 0.5 * total  # what the filter saves


def test_a_pulse_wider_than_glitch_us_is_kept():
    """The rule at its edge: levels of 9.9 us go, 10.1 us stay (default 10 us)."""
    t = np.array([0.0, 9.9e-6, 1e-3, 1e-3 + 10.1e-6])
    kept, lv, glitches = drop_glitches(t, [True, False, True, False], GLITCH_US * 1e-6)
    assert kept.tolist() == t[2:].tolist() and glitches.tolist() == [0.0]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_drop_glitches_matches_a_plain_python_reference(seed):
    rng = np.random.default_rng(seed)
    dt = np.where(rng.random(4000) < 0.2, rng.uniform(0.1e-6, 9e-6, 4000), rng.uniform(11e-6, 300e-6, 4000))
    t = np.cumsum(dt)
    lv = np.arange(t.size) % 2 == 0
    kept, klv, glitches = drop_glitches(t, lv, 10e-6)
    ref, ref_lv, ref_g, i = [], [], [], 0
    while i < t.size:  # a burst: transitions each less than 10 us after the one before
        j = i
        while j + 1 < t.size and t[j + 1] - t[j] < 10e-6:
            j += 1
        if (j - i) % 2 == 0:
            ref.append(t[i])
            ref_lv.append(lv[i])
        if j > i:
            ref_g.append(t[i])
        i = j + 1
    assert kept.tolist() == ref and klv.tolist() == ref_lv and glitches.tolist() == ref_g and len(ref_g) > 100


def test_gap_quality_tells_the_clean_edge():
    """A tooth before the gap whose rising edge is 0.45 pitch late spoils the rising edges' gap."""
    rise, fall = _wheel(teeth=36, missing=1)
    pos = np.rint((rise - 2e-3) / (60.0 / 3000.0 / 36)).astype(int) % 36
    late = rise + np.where(pos == 34, 0.45 * 60.0 / 3000.0 / 36, 0.0)
    assert gap_quality(fall, 1) == (23, 23)  # 24 gaps in 25 revolutions
    assert gap_quality(rise, 1) == (23, 23)
    clean, n = gap_quality(late, 1)
    assert clean == 0 and n >= 23
