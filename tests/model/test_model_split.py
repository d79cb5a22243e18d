"""The cycle split of a recording and the results table that says which row to trust.

`Split.choose` fits any recording of `MIN_SPLIT_CYCLES` or more (the default 100/40/10 when it
leaves `MIN_TEST_CYCLES`, fractions of the cycles below); a split that does not fit is an error
naming `--train-cycles`, `--val-cycles` and `--gap` with values that do fit. `format_table` stays
within `MAX_LINE_CHARS` and marks the best row on the validation cycles, not on the scored ones.
"""

from __future__ import annotations

import re
from dataclasses import replace

import numpy as np
import pytest

from crankpress.cli.model import best_text
from crankpress.cli.study import ROWS, StudySettings, job_settings
from crankpress.model.estimator import EstimatorKind
from crankpress.model.evaluate import BEST_MARK, best_method, cycle_errors, format_table, rank_value, summarise
from crankpress.model.workflow import (
    CHOSEN_NOTE,
    DEFAULT_SPLIT,
    MIN_SPLIT_CYCLES,
    MIN_TEST_CYCLES,
    Split,
    TrainSettings,
    split_counts,
)
from crankpress.wording import MAX_LINE_CHARS

ADVICE = re.compile(r"--train-cycles (\d+) --val-cycles (\d+) --gap (\d+)")


def _counts(split: Split, n: int) -> tuple[int, int, int, int]:
    gap = n - len(split.train) - len(split.val) - len(split.test)
    return len(split.train), len(split.val), gap, len(split.test)


def test_a_split_is_chosen_that_fits_every_recording_from_the_minimum():
    for n in range(MIN_SPLIT_CYCLES, 1000):
        split = Split.choose(n)
        n_train, n_val, gap, n_test = _counts(split, n)
        assert split.chosen and n_train >= 5 and n_val >= 2 and gap >= 0, n
        # consecutive, in order: training, validation, gap, test to the last cycle
        assert np.array_equal(np.concatenate([split.train, split.val]), np.arange(n_train + n_val)), n
        assert split.test.tolist() == list(range(n_train + n_val + gap, n)), n
        if n >= sum(DEFAULT_SPLIT) + MIN_TEST_CYCLES:
            assert (n_train, n_val, gap) == DEFAULT_SPLIT and n_test >= MIN_TEST_CYCLES, n
        else:  # half, a fifth, a twentieth; at least a quarter left to test
            assert (n_train, n_val, gap) == (n // 2, n // 5, n // 20) and n_test >= n / 4, n


def test_sixty_cycles_say_the_split_and_what_the_default_needs():
    assert split_counts(60) == (30, 12, 3)
    split = Split.choose(60)
    assert split.describe(60) == "60 usable cycles: 30 training, 12 validation, gap 3, 15 unseen test cycles"
    assert split.departs(60) and not Split.choose(60, 30, 12, 3).departs(60)  # the same split, given
    assert CHOSEN_NOTE == ("(chosen: the default 100/40/10 needs 160 cycles; or give --train-cycles, --val-cycles "
                           "and --gap)")
    assert len(CHOSEN_NOTE) + 2 <= MAX_LINE_CHARS  # printed indented under the split
    long = Split.choose(400)  # the default itself: nothing to explain
    assert long.describe(400) == "400 usable cycles: 100 training, 40 validation, gap 10, 250 unseen test cycles"
    assert long.chosen and not long.departs(400)


def test_a_held_out_recording_of_the_default_length_says_no_chosen_split():
    """A held-out recording trains on none of its cycles by design (multi.multi_split gives it the chosen
    split's validation cycles and gap): with 199 cycles its 0/40/10 is the default's validation and gap, not
    a split chosen for too few cycles, which `train` said before (CHOSEN_NOTE under the table)."""
    for n, departs in ((199, False), (100, True)):  # 100 cycles: a fifth and a twentieth, chosen
        held = replace(Split.sequential(n, 0, *split_counts(n)[1:]), chosen=True)
        assert len(held.train) == 0 and held.departs(n, held_out=True) is departs
        assert held.departs(n)  # as a trained recording's split it departs from the default


def test_one_cycle_is_too_few_in_the_singular():
    with pytest.raises(ValueError, match=r"^1 usable cycle is too few to choose a split \(at least "):
        Split.choose(1)


@pytest.mark.parametrize("n", range(3, MIN_SPLIT_CYCLES))
def test_too_few_cycles_to_choose_a_split_name_the_options_with_values_that_fit(n):
    with pytest.raises(ValueError, match="too few to choose a split") as err:
        Split.choose(n)
    msg = str(err.value)
    assert all(o in msg for o in ("--train-cycles", "--val-cycles", "--gap")) and msg.endswith("record more cycles")
    n_train, n_val, gap = map(int, ADVICE.search(msg).groups())
    assert len(Split.choose(n, n_train, n_val, gap).test) >= 1  # the advice works


def test_a_given_split_that_does_not_fit_names_the_options_and_values_that_fit():
    for n in range(3, 151):
        with pytest.raises(ValueError) as err:
            Split.choose(n, n_train=100)  # val and gap: the defaults, 40 and 10
        msg = str(err.value)
        assert msg.startswith(f"{n} cycles cannot hold 100 training + 40 validation cycles and a gap of 10")
        assert all(o in msg for o in ("--train-cycles", "--val-cycles", "--gap"))
        n_train, n_val, gap = map(int, ADVICE.search(msg).groups())
        split = Split.choose(n, n_train, n_val, gap)
        assert not split.chosen and len(split.test) >= 1, n
        if n >= MIN_SPLIT_CYCLES:  # the advice is the split train would choose
            assert (n_train, n_val, gap) == split_counts(n), n


def test_fewer_than_three_cycles_cannot_be_split():
    for n in (0, 1, 2):
        with pytest.raises(ValueError, match=r"record more cycles \(a split needs at least 3"):
            Split.choose(n, 1, 1, 0)


def test_given_options_keep_the_defaults_for_the_others_and_are_not_chosen():
    split = Split.choose(300, n_train=20)
    assert _counts(split, 300) == (20, 40, 10, 230) and not split.chosen
    assert _counts(Split.choose(60, 10, 10, 0), 60) == (10, 10, 0, 40)
    assert TrainSettings().train_cycles is None  # train_recordings chooses


def test_the_study_gives_every_split_so_its_cycle_counts_stay():
    s = StudySettings()
    for key in (*ROWS, "multi"):
        ts = job_settings(s, key, 0)
        assert None not in (ts.train_cycles, ts.val_cycles, ts.gap), key
    ts = job_settings(s, next(k for k in ROWS), 0)
    split = Split.choose(s.cycles - 1, ts.train_cycles, ts.val_cycles, ts.gap)
    assert (len(split.train), len(split.val), int(split.test[0])) == (s.train_cycles, s.val_cycles, s.test_from)


def _summaries(factors: dict) -> dict:
    th = np.arange(-120, 600)
    p = 1 + 10 * np.exp(-0.5 * ((th[None, :] % 240 + 120) % 240 - 120 - 15) ** 2 / 200) * np.ones((4, 1))
    return {k: summarise(cycle_errors(p * f, p)) for k, f in factors.items()}


K = EstimatorKind
#: On the scored cycles the inverse model is best (1.0 %), on the validation cycles the lagged inverse.
TEST = _summaries({K.RAGD: 1.06, K.TEACHER_FORCED: 0.97, K.PHYSICAL_INVERSE: 1.2, K.AVERAGE_CYCLE: 1.1,
                   K.INVERSE_MODEL: 1.01, K.LAGGED_INVERSE: 1.02})
VALIDATION = {K.RAGD: 6.21, K.TEACHER_FORCED: 3.0, K.PHYSICAL_INVERSE: 20.0, K.AVERAGE_CYCLE: 10.0,
              K.INVERSE_MODEL: None, K.LAGGED_INVERSE: 0.14}


@pytest.mark.parametrize("fmt", ["text", "markdown"])
def test_the_table_marks_the_best_row_on_the_validation_cycles_and_fits_100_characters(fmt):
    assert rank_value(TEST[K.INVERSE_MODEL]) == pytest.approx(1.0)  # best on the scored cycles
    table = format_table(TEST, fmt, validation=VALIDATION)
    lines = table.splitlines()
    assert max(map(len, lines)) <= MAX_LINE_CHARS
    blocks = [b for b in table.split("\n\n") if "method" in b]
    marked = [line for line in lines if line.lstrip("| ").startswith(f"{BEST_MARK} ") and "best on" not in line]
    assert len(blocks) > 1 and len(marked) == len(blocks)  # once per block of columns
    assert all(line.lstrip("| ").startswith(f"{BEST_MARK} lagged inverse") for line in marked)
    row = next(line for line in lines if "lagged inverse" in line)
    assert "0.14" in row and "2.00" in row  # its validation score beside its figure on the scored cycles
    assert lines[-1].startswith(f"{BEST_MARK} best on the validation cycles")
    inverse = next(line for line in lines if "inverse model" in line)
    assert re.search(r"inverse model\W+-\W", inverse)  # no validation score: "-", never marked
    plain = format_table(TEST, fmt)  # without validation scores: no column, no mark
    assert BEST_MARK not in plain and "validation" not in plain and max(map(len, plain.splitlines())) <= 100


def test_best_method_skips_missing_scores_and_takes_the_first_of_equal_ones():
    assert best_method(VALIDATION) is K.LAGGED_INVERSE
    assert best_method({"a": 1.0, "b": 1.0, "c": float("nan")}) == "a"
    assert best_method({"a": None, "b": float("nan")}) is None


def test_the_summary_line_names_the_best_row_and_the_default_model():
    assert best_text(VALIDATION) == ("best on the validation cycles: lagged inverse (0.14 %); "
                                     "the default model RAGD: 6.21 %")
    assert best_text({**VALIDATION, K.RAGD: 0.1}) == "best on the validation cycles: RAGD (0.10 %), the default model"
    assert best_text(None).startswith("best row: not marked") and "retrain" in best_text(None)


def test_the_default_line_tells_two_close_scores_apart():
    """0.1637 % against 0.1642 % read "0.164 % against 0.164 %" (one recording of a five-cylinder, 50
    epochs): the figures take the digits that tell them apart, three when those do."""
    from types import SimpleNamespace

    from crankpress.cli.model import default_text

    def line(value, other):
        doc = {"method": "RAGD", "value": value, "runner_up": "lagged inverse", "runner_up_value": other,
               "reason": "the best on the validation cycles of all methods"}
        return " ".join(default_text(SimpleNamespace(provenance={"default": doc})).split())

    assert "RAGD (0.1637 % on the validation cycles against 0.1642 % of the next, lagged inverse)" in \
        line(0.16372, 0.16417)
    assert "RAGD (0.0468 % on the validation cycles against 0.0473 % of the next, RAGD)" not in line(0.0468, 0.0473)
    assert "(0.0468 % on the validation cycles against 0.0473 % of the next" in line(0.0468, 0.0473)
    assert "(0.2 % on the validation cycles against 0.2 % of the next" in line(0.2, 0.2)  # equal: as they are
