"""The per-cycle results on CAN: the shipped DBC is the generated one, and frames of the encoder
decode with it (cantools) to the figures within its resolution, NaN as invalid, beyond the range
sent as its end and flagged (never wrapped); the log writer's frames read back with python-can's reader."""

from __future__ import annotations

import math
from dataclasses import fields, replace

import can
import cantools
import pytest

from crankpress.process.can_results import (
    BEYOND_RANGE_FLAG,
    DEFAULT_BASE_ID,
    HOLD_CYCLES,
    INVALID_RAW,
    MAX_CYLINDERS,
    ResultsCanError,
    ResultsCanSink,
    ResultsEncoder,
    can_figures,
    figure_encoding,
    results_dbc,
    results_frames,
    results_layout,
    shipped_dbc_path,
    write_results_log,
)
from crankpress.recording.blocks import CycleFlag, CycleMetrics, Marker

REGENERATE = "crankpress results-dbc -o process/crankpress_results.dbc --overwrite"


@pytest.fixture(scope="module")
def shipped():
    return cantools.database.load_file(shipped_dbc_path())


def _metrics(cycle: int = 7, cylinder: int = 1, **figures: float) -> CycleMetrics:
    base = {name: 1.0 for name in can_figures()}
    base.update(figures)
    kw = {f.name: base[f.name] for f in fields(CycleMetrics) if f.name in base}
    return CycleMetrics(cycle=cycle, cylinder=cylinder, firing_tdc_deg=0.0, time_s=0.5, **kw)


def _decoded(db, frames) -> dict:
    """Figure name -> decoded value (choices kept: ``"invalid"``), merged over the frames."""
    out: dict = {}
    for f in frames:
        for name, value in db.decode_message(f.frame_id, f.data).items():
            out[name.split("_", 1)[1]] = value
    return out


def test_shipped_dbc_is_the_generated_one():
    assert shipped_dbc_path().read_text() == results_dbc(), \
        f"the shipped DBC is not the layout's: regenerate it with `{REGENERATE}`"


def test_every_figure_of_the_block_is_in_the_dbc(shipped):
    figures = can_figures()
    assert "pmax_bar" in figures and "mfb50_deg" in figures and "saturation_fraction" in figures
    assert not {"cycle", "cylinder", "flags", "source", "time_s", "pmax_band_bar"} & set(figures)
    for cyl in (1, MAX_CYLINDERS):
        names = {s.name for m in shipped.messages for s in m.signals}
        assert {f"C{cyl}_{f}" for f in figures} <= names
    assert shipped.get_message_by_frame_id(DEFAULT_BASE_ID).name == "CP_Status"
    assert max(m.frame_id for m in shipped.messages) <= 0x7FF


@pytest.mark.parametrize("fd", [False, True])
def test_figures_round_trip_within_the_resolution(shipped, fd):
    """Values across each figure's range, its ends, NaN, beyond the ends and infinities."""
    layout = results_layout(fd=fd)
    db = shipped if not fd else cantools.database.load_string(results_dbc(fd=True), "dbc")
    enc = ResultsEncoder(layout, 4)
    for fraction in (0.0, 0.123456, 0.5, 0.987654, 1.0):
        values = {}
        for name in can_figures():
            e = figure_encoding(name)
            values[name] = e.minimum + fraction * (e.maximum - e.minimum)
        m = _metrics(cycle=300, cylinder=4, **values)
        frames = enc.cycle_frames(m)
        assert len(frames) == -(-len(can_figures()) // layout.figures_per_frame)
        assert all(len(f.data) == layout.frame_bytes for f in frames)
        got = _decoded(db, frames)
        for name, value in values.items():
            assert got[name] == pytest.approx(value, abs=figure_encoding(name).scale_per_bit / 2 * 1.0001), name
        assert got["cycle_counter"] == 300 % 256 and got["flags"] == 0
    beyond = {name: (figure_encoding(name).maximum + 1e6 if i % 2 else figure_encoding(name).minimum - 1e6)
              for i, name in enumerate(can_figures())}
    frames = enc.cycle_frames(_metrics(**beyond))
    got = _decoded(db, frames)
    for i, name in enumerate(can_figures()):
        e = figure_encoding(name)
        assert got[name] == pytest.approx(e.maximum if i % 2 else e.minimum, abs=1e-9), name
    assert all(f.data[1] == BEYOND_RANGE_FLAG for f in frames)  # every message holds one: every one flagged
    infinite = {name: (math.inf if i % 2 else -math.inf) for i, name in enumerate(can_figures())}
    got = _decoded(db, enc.cycle_frames(_metrics(**infinite)))
    assert [got[n] for n in can_figures()] == pytest.approx(
        [figure_encoding(n).maximum if i % 2 else figure_encoding(n).minimum for i, n in enumerate(can_figures())])


def test_a_figure_beyond_its_range_is_sent_as_its_end_and_flagged(shipped):
    """A Pmax of 720.5 bar (beyond 0 .. 655.34 bar) would wrap to 65.14 bar in 16 bits: it is sent as
    655.34 bar and its message's flags carry BEYOND_RANGE_FLAG beside the cycle's own; a value within
    half a resolution of the end is that end, not flagged; the sink's report names the first."""
    assert max(CycleFlag) < BEYOND_RANGE_FLAG  # the bus's bit is none of the cycle's
    layout = results_layout()
    enc = ResultsEncoder(layout, 6)
    heat = figure_encoding("heat_gross_j")
    mfb50 = figure_encoding("mfb50_deg")
    m = replace(_metrics(cycle=41, cylinder=5, pmax_bar=720.5, mfb50_deg=mfb50.minimum - 3.0,
                         heat_gross_j=heat.maximum + 0.4 * heat.scale_per_bit), flags=int(CycleFlag.SATURATED))
    frames = enc.cycle_frames(m)
    got = _decoded(shipped, frames)
    assert got["pmax_bar"] == pytest.approx(655.34, abs=1e-9)  # not (72050 - 65536) * 0.01 = 65.14
    assert got["mfb50_deg"] == pytest.approx(mfb50.minimum, abs=1e-9)
    assert got["heat_gross_j"] == pytest.approx(heat.maximum, abs=1e-9)
    per = layout.figures_per_frame
    figures = list(can_figures())
    outside = {figures.index("pmax_bar") // per, figures.index("mfb50_deg") // per}
    assert figures.index("heat_gross_j") // per not in outside
    for k, f in enumerate(frames):
        flags = shipped.decode_message(f.frame_id, f.data)["C5_flags"]
        assert flags == CycleFlag.SATURATED | (BEYOND_RANGE_FLAG if k in outside else 0), k
    assert enc.beyond_range == 2
    assert enc.beyond_range_line() == ("2 figures beyond the DBC's range sent as its end, their messages flagged "
                                       "0x80 (first: cycle 41 cylinder 5 pmax_bar = 720.5 > 655.34 bar)")
    with can.Bus(interface="virtual", channel="beyond-range") as bus:
        sink = ResultsCanSink(bus, ResultsEncoder(layout, 6))
        sink(m)
        sink(replace(m, cycle=42, pmax_bar=80.0, mfb50_deg=8.0))
        sink.close()  # the cycles held for the other cylinders go out
    assert sink.encoder.beyond_range == 2  # the in-range cycle adds none
    assert sink.summary().endswith("; 2 figures beyond the DBC's range sent as its end, their messages "
                                   "flagged 0x80 (first: cycle 41 cylinder 5 pmax_bar = 720.5 > 655.34 bar)")
    assert ResultsEncoder(layout, 6).beyond_range_line() is None


def test_nan_figures_are_invalid_and_flags_are_sent(shipped):
    enc = ResultsEncoder(results_layout(), 3)
    m = replace(_metrics(cylinder=3, pmax_bar=152.37), mfb10_deg=math.nan, mfb90_deg=math.nan,
                flags=int(CycleFlag.PMAX_AT_EDGE | CycleFlag.SATURATED))
    got = _decoded(shipped, enc.cycle_frames(m))
    assert got["mfb10_deg"] == "invalid" and got["mfb90_deg"] == "invalid"
    assert got["pmax_bar"] == pytest.approx(152.37, abs=0.005)
    assert got["flags"] == CycleFlag.PMAX_AT_EDGE | CycleFlag.SATURATED
    raw = shipped.decode_message(enc.cycle_frames(m)[1].frame_id, enc.cycle_frames(m)[1].data, decode_choices=False,
                                 scaling=False)
    assert raw["C3_mfb10_deg"] == INVALID_RAW


def test_status_frames_follow_each_cycle(shipped):
    enc = ResultsEncoder(results_layout(), 2)
    blocks = [_metrics(cycle=c, cylinder=k) for c in (4, 5, 6) for k in (1, 2)]
    frames = list(results_frames(enc, blocks))
    status = [shipped.decode_message(f.frame_id, f.data) for f in frames if f.frame_id == DEFAULT_BASE_ID]
    assert [(s["status_state"], s["status_last_cycle"]) for s in status] == \
        [("started", "none"), ("running", 4), ("running", 5), ("running", 6), ("finished", 6)]
    assert [s["status_counter"] for s in status] == [0, 1, 2, 3, 4]
    assert {s["status_cylinders"] for s in status} == {2}
    assert len(frames) == len(status) + 6 * -(-len(can_figures()) // 3)


def _sent(frames) -> list[tuple[int, int]]:
    """(cycle counter, cylinder) of each cylinder's first figure frame among ``frames``."""
    return [(f.data[0], (f.frame_id - DEFAULT_BASE_ID) // 32) for f in frames
            if f.frame_id != DEFAULT_BASE_ID and (f.frame_id - DEFAULT_BASE_ID) % 32 == 0]


def test_cycles_are_sent_in_cycle_order():
    """The order the chain hands on a four-cylinder engine's cycles (cylinder 1 up to two cycles
    ahead, its first cycle skipped): each cycle goes out complete, in cycle order, as soon as
    every cylinder delivered it or reported it skipped."""
    handed = [(1, 3), (1, 4), (2, 1), (3, 1), (1, 2), (2, 2), (2, 3), (2, 4), (4, 1), (3, 2), (3, 3), (3, 4)]
    enc = ResultsEncoder(results_layout(), 4)
    assert enc.feed(Marker(0.0, "skipped_cycle", "cycle 1 cylinder 1: no pressure", "/derived/cycles",
                           {"cycle": "1", "cylinder": "1"})) == []
    out = [_sent(enc.feed(_metrics(c, k))) for c, k in handed]
    assert out[:4] == [[], [], [], []]
    assert out[4] == [(1, 2), (1, 3), (1, 4)]  # cycle 1 complete with its last cylinder
    assert out[7] == [(2, 1), (2, 2), (2, 3), (2, 4)]
    assert out[11] == [(3, 1), (3, 2), (3, 3), (3, 4)]
    assert _sent(enc.end()) == [(4, 1)]
    assert _sent(results_frames(ResultsEncoder(results_layout(), 4), [_metrics(c, k) for c, k in handed])) == \
        sorted(handed)


def test_a_silent_cylinder_holds_its_cycles_for_a_while():
    enc = ResultsEncoder(results_layout(), 3)
    out = [_sent(enc.feed(_metrics(c, k))) for c in range(1, HOLD_CYCLES + 3) for k in (1, 2)]  # cylinder 3 silent
    first = next(i for i, o in enumerate(out) if o)
    assert first == 2 * HOLD_CYCLES and out[first] == [(1, 1), (1, 2)]  # at the first block of cycle 1 + HOLD_CYCLES
    assert [c for o in out + [_sent(enc.end())] for c, _ in o] == sorted(2 * list(range(1, HOLD_CYCLES + 3)))


def test_layout_refusals():
    with pytest.raises(ResultsCanError, match=r"--results-base-id 0x700: .* at most 0x660, or --results-extended-id"):
        results_layout(base_id=0x700)
    assert results_layout(base_id=0x18FF0000, extended=True).status_id == 0x18FF0000
    with pytest.raises(ResultsCanError, match="1 .. 12 cylinders, the engine has 16"):
        ResultsEncoder(results_layout(), 16)
    with pytest.raises(ResultsCanError, match=r"figure 'knock_index' has no CAN encoding.*add it to FIGURE_ENCODINGS"):
        results_layout(figures=("pmax_bar", "knock_index"))


@pytest.mark.parametrize("suffix", [".asc", ".blf"])
def test_log_file_reads_back(tmp_path, shipped, suffix):
    blocks = [_metrics(cycle=c, cylinder=k, pmax_bar=40.0 + c + k / 10) for c in range(3) for k in (1, 2, 3)]
    for b in blocks:
        object.__setattr__(b, "time_s", 0.1 * b.cycle + 0.01 * b.cylinder)
    path = tmp_path / f"results{suffix}"
    n = write_results_log(blocks, path, results_layout(), 3)
    msgs = list(can.LogReader(str(path)))
    per = -(-len(can_figures()) // 3)  # frames per cylinder and cycle
    assert len(msgs) == n == 9 * per + 5  # the start, a status after each of the 3 cycles, the end
    pmax = [shipped.decode_message(m.arbitration_id, m.data) for m in msgs if (m.arbitration_id - 0x400) % 32 == 0
            and m.arbitration_id != DEFAULT_BASE_ID]
    assert [list(d.values())[2] for d in pmax] == pytest.approx([b.pmax_bar for b in blocks], abs=0.005)
    stamps = [m.timestamp - msgs[0].timestamp for m in msgs if m.arbitration_id != DEFAULT_BASE_ID]  # .asc: relative
    assert stamps[::per] == pytest.approx([b.time_s - blocks[0].time_s for b in blocks], abs=1e-5)


def test_the_docs_table_is_the_encodings():
    """docs/can-results.md lists every unit rule and own entry with its scale and offset."""
    import re
    from pathlib import Path

    from crankpress.process.can_results import FIGURE_ENCODINGS, INTEGER_ENCODING, UNIT_ENCODINGS

    text = (Path(__file__).resolve().parents[2] / "docs" / "can-results.md").read_text()
    rows = re.findall(r"^\| (`[^|]+`[^|]*|an integer field[^|]*) \| ([-\d.]+)[^|]*\| ([-\d.]+) \|", text, re.M)
    documented = {}
    for names, scale, offset in rows:
        for name in re.findall(r"`(\w+)`", names) or ["integer"]:
            documented[name] = (float(scale), float(offset))
    wanted = {**{k: (e.scale_per_bit, e.offset) for k, e in {**UNIT_ENCODINGS, **FIGURE_ENCODINGS}.items()},
              "integer": (INTEGER_ENCODING.scale_per_bit, INTEGER_ENCODING.offset)}
    assert documented == wanted
