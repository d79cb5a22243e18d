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


def test_fit_wraps_at_the_line_limit_and_keeps_quoted_commands_whole():
    from crankpress.wording import MAX_LINE_CHARS, fit

    assert fit("  short line") == "  short line"
    words = "  warning: " + " ".join(f"word{i}" for i in range(60)) + " run `crankpress tdc some/file.mcap --fired`"
    lines = fit(words).split("\n")
    assert len(lines) >= 4 and all(len(line) <= MAX_LINE_CHARS for line in lines)
    assert lines[0].startswith("  warning: word0") and all(line.startswith("    ") for line in lines[1:])
    assert " ".join(fit(words).split()) == " ".join(words.split())  # nothing lost, nothing added
    assert sum("`crankpress tdc some/file.mcap --fired`" in line for line in lines) == 1
