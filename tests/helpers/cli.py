"""The command line in tests: simulated files made one way (:func:`processed_run`), and the rule
that every error crankpress names says what to do (:func:`says_what_to_do`), checked on every
command the tests run through ``crankpress.cli.main`` (:func:`errors_say_what_to_do`, an autouse
fixture of tests/conftest.py)."""

from __future__ import annotations

import re
import sys
from pathlib import Path

import pytest

#: Verbs a fix starts with, in the imperative ("record more cycles", "or pass --overwrite").
IMPERATIVES = (
    "add", "allow", "bring", "build", "calibrate", "change", "check", "choose", "convert", "copy", "correct", "create",
    "declare", "delete", "drop", "edit", "export", "fix", "free", "give", "import", "increase", "install",
    "keep", "leave", "let", "list", "load", "lower", "make", "map", "move", "name", "open", "pass", "pick",
    "process", "put", "raise", "re-export", "re-record", "read", "record", "recover", "reduce", "remove",
    "rename", "repair", "replace", "report", "rerun", "retrain", "run", "save", "see", "select", "set",
    "shorten", "split", "start", "state", "switch", "train", "try", "turn", "use", "wait", "write",
)

#: Where a fix may start: after a clause of the problem (``;`` ``:`` ``,`` ``(`` a dash, a full
#: stop or a question mark), optionally joined by "or", "then", "and", "else" or "please", or after "to fix it,".
_FIX = re.compile(
    r"(?:[;:,(.?]|\s[-\u2013\u2014])\s*(?:(?:or|then|and|else|please|instead|otherwise),?\s+)*"
    r"(?:to fix (?:it|this),\s+)?(?:" + "|".join(re.escape(v) for v in IMPERATIVES) + r")\b",
    re.IGNORECASE)

#: argparse's own usage errors: printed under the usage line, which shows the accepted form
#: (and "invalid choice" lists the choices), so they count as saying what to do.
ARGPARSE_OWN = re.compile(
    r"^(?:unrecognized arguments: |the following arguments are required: |ambiguous option: "
    r"|one of the arguments .* is required|argument \S+(?: \S+)?: (?:invalid choice: |expected |"
    r"invalid \w+ value: |not allowed with argument |ignored explicit argument ))")

#: A value an option refused with the range it must lie in (``argument --cycles: '0': must be a
#: whole number >= 1``): the requirement on the named option is what to do.
OPTION_VALUE = re.compile(r"^argument -[\w/-]+: '[^']*': must be \S")

#: An error line crankpress prints: ``error: ...`` (``main``) or ``crankpress CMD: error: ...``
#: (a parser error).
_ERROR_LINE = re.compile(r"^(?:crankpress(?: [\w-]+)?: )?error: (?P<message>.*)$")


def says_what_to_do(message: str) -> bool:
    """Whether the error ``message`` (the text after ``error:``) says what to do about the problem
    it describes: after the problem (a first clause, never at the very start), a clause begins
    with an imperative of :data:`IMPERATIVES` ("...; record more cycles", "..., or pass
    --overwrite", "... (use --gap 0)"), and that fix is in the message's last sentence (split at
    "; ", ". " and "? "), so that a message does not end on a further problem. argparse's own usage
    errors (:data:`ARGPARSE_OWN`) count: the usage line above them shows the accepted form; so
    does an option's value refused with what it must be (:data:`OPTION_VALUE`)."""
    text = " ".join(message.split())
    if ARGPARSE_OWN.match(text) or OPTION_VALUE.match(text):
        return True
    sentences = re.split(r";\s+|\.\s+(?=[a-z(])|\?\s+", text)
    last_start = len(text) - len(sentences[-1])
    return any(m.start() > 0 and m.end() > last_start for m in _FIX.finditer(text))


def error_messages(stderr: str) -> list[str]:
    """The messages of the ``error:`` lines of a command's ``stderr``."""
    return [m["message"] for line in stderr.splitlines() if (m := _ERROR_LINE.match(line))]


def check_error_output(status: object, stderr: str, argv: object = None) -> None:
    """Fail the test when a command that ended with status 2 (an error crankpress names) printed
    an ``error:`` line that does not say what to do (:func:`says_what_to_do`)."""
    if status != 2:
        return
    for message in error_messages(stderr):
        if not says_what_to_do(message):
            pytest.fail(f"crankpress {' '.join(map(str, argv or []))!s}: the error does not say what to do "
                        f"(end it with e.g. '; use ...', '; pass --...'): error: {message}", pytrace=False)


class _Tee:
    """A text stream that writes to ``inner`` and keeps a copy."""

    def __init__(self, inner):
        self.inner = inner
        self.parts: list[str] = []

    def write(self, text: str) -> int:
        self.parts.append(text)
        return self.inner.write(text)

    def close(self) -> None:  # the command's BrokenPipeError path closes stderr
        pass

    def __getattr__(self, name: str):
        return getattr(self.inner, name)


@pytest.fixture(autouse=True)
def errors_say_what_to_do(monkeypatch):
    """Every command a test runs through ``crankpress.cli.main`` that ends with status 2 (returned,
    or argparse's ``SystemExit(2)``) is checked with :func:`check_error_output`; the failure is
    ``pytest.fail``'s, which ``main``'s ``except Exception`` lets through."""
    import crankpress.cli as cli

    run = cli._run

    def checked_run(argv):
        tee = _Tee(sys.stderr)
        sys.stderr = tee
        status: object = None
        try:
            status = run(argv)
        except SystemExit as exc:
            status = exc.code
            raise
        finally:
            if sys.stderr is tee:
                sys.stderr = tee.inner
            check_error_output(status, "".join(tee.parts), argv)
        return status

    monkeypatch.setattr(cli, "_run", checked_run)


def processed_run(d, *, cycles: int, seed: int, output: str):
    """Record a coast-down and a 1000 rpm 10 Nm run into folder ``d``, calibrate the encoder
    (``enc.json``) and process the run into ``d / output`` through the CLI; returns ``d``.

    The raw files are ``coast.mcap`` and ``run.mcap``; every step's exit status is checked.
    """
    from crankpress.acquire.capture import record
    from crankpress.acquire.sim.testbed import SimTestBed
    from crankpress.cli import main

    record(SimTestBed(mode="coast_down"), d / "coast.mcap", progress=False)
    record(SimTestBed(speed_rpm=1000, load_nm=10, cycles=cycles, seed=seed), d / "run.mcap", progress=False)
    assert main(["calibrate", str(d / "coast.mcap"), "-o", str(d / "enc.json")]) == 0
    assert main(["process", str(d / "run.mcap"), "--encoder", str(d / "enc.json"),
                 "-o", str(d / output), "-q"]) == 0
    return d


#: The edits of ``crankpress sim-config``'s output that make its engine a four-cylinder firing 1-3-4-2
#: (with a fourth pressure channel).
FOUR_CYLINDERS = {"n_cylinders = 3\n": "n_cylinders = 4\n",
                  "firing_tdc_deg = [0.0, 240.0, 480.0]\n": "firing_tdc_deg = [0.0, 540.0, 180.0, 360.0]\n",
                  '"p_cyl3", "p_man"]': '"p_cyl3", "p_cyl4", "p_man"]'}


def four_cylinder_bed(tmp: Path) -> Path:
    """The simulator's configuration with a four-cylinder engine (:data:`FOUR_CYLINDERS`), written by
    ``crankpress sim-config`` to ``tmp/bed.toml``; its path."""
    from crankpress.cli import main

    path = tmp / "bed.toml"
    assert main(["sim-config", "-o", str(path)]) == 0
    text = path.read_text()
    for old, new in FOUR_CYLINDERS.items():
        assert old in text
        text = text.replace(old, new)
    path.write_text(text)
    return path
