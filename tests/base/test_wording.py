"""The command line's one way of saying counts, ratios and durations."""

import pytest

from crankpress.wording import factor, plural, seconds


@pytest.mark.parametrize(("count", "word", "expected"), [
    (0, "revolution", "0 revolutions"), (1, "revolution", "1 revolution"), (57, "cycle", "57 cycles"),
    (2, "match", "2 matches"), (1, "is", "1 is"), (3, "is", "3 are"),
])
def test_plural(count, word, expected):
    assert plural(count, word) == expected


@pytest.mark.parametrize(("value", "expected"), [
    (0.0043, "0.0043x"), (0.43, "0.43x"), (8.24, "8.2x"), (12.34, "12.3x"), (114.3, "114x"),
    (0.0, "-"), (float("nan"), "-"), (-1.0, "-"),
])
def test_factor_never_zero(value, expected):
    assert factor(value) == expected


@pytest.mark.parametrize(("value", "expected"), [
    (0.0, "0 s"), (0.0004, "< 1 ms"), (0.0537, "0.0537 s"), (2.847, "2.85 s"), (48.0, "48.0 s"),
    (99.97, "100 s"), (123.4, "123 s"), (700.0, "11 min 40 s"), (float("inf"), "-"),
])
def test_seconds(value, expected):
    assert seconds(value) == expected
