"""The rule every error of the CLI tests is held to (tests/helpers/cli.py): the error line says
what to do after the problem. The rule itself must refuse a message without a fix."""

from __future__ import annotations

import pytest
from helpers.cli import check_error_output, says_what_to_do

from crankpress.cli import main


@pytest.mark.parametrize("message", [
    "run.mcap: 57 cycles cannot hold 100 training + 40 validation cycles; record more cycles",
    "out.mcap exists; crankpress never overwrites a recording (choose another -o name, or pass --overwrite)",
    "x.mcap: No such file or directory; check the path",
    "--coast-down and --motored exclude each other: --coast-down records the rig; give one",
    "argument --cycles: '0': must be a whole number >= 1",
    "unrecognized arguments: --frobnicate",
    "argument --pegging: invalid choice: 'x' (choose from 'auto', 'two_bdc')",
])
def test_messages_that_say_what_to_do(message):
    assert says_what_to_do(message)


@pytest.mark.parametrize("message", [
    "run.mcap: no such file",
    "enc.json: mark angles are not increasing within one revolution (from about 0 to below 360 deg)",
    "bed.toml: encoder.ppr = 0 is outside the plausible range 36 .. 7200",
    "use --step 1",  # a fix without the problem
    "x.mcap: damaged; use recover; the file stays short",  # the fix is not the end
    "mapping: [edges] column 'a' is not in the file; its columns: 'b', 'c'",
    "a record of 3 cycles is too short",  # "record" as a noun, at no clause start
])
def test_messages_without_a_fix(message):
    assert not says_what_to_do(message)


def test_a_command_whose_error_says_no_fix_fails_the_test():
    with pytest.raises(pytest.fail.Exception, match="does not say what to do"):
        check_error_output(2, "error: run.mcap: no such file\n", ["process", "run.mcap"])
    check_error_output(3, "error: internal error in crankpress ...\n")  # not an error crankpress names
    check_error_output(2, "usage: crankpress process ...\ncrankpress process: error: unrecognized arguments: --x\n")


def test_the_check_runs_on_main(tmp_path):
    """The autouse fixture wraps every ``main``: a missing input's error passes it (it says what to
    do) and returns its status untouched."""
    assert main(["info", str(tmp_path / "none.mcap")]) == 2
