"""What the docs state about the command line is what it does: every ``--option`` the docs give
a command is an option of that command's parser, and every figure in :data:`CLAIMS` (a default,
a count of baselines, a grid step, a chunk size ...), found in its document by a pattern, equals
the value in the code (a parser default or a module constant). A default changed on one side
only fails here. The file names of ``crankpress --help``'s typical session are the README's."""

from __future__ import annotations

import inspect
import re
from collections.abc import Callable
from pathlib import Path

import pytest

from crankpress.cli import DESCRIPTION, build_parser

ROOT = Path(__file__).resolve().parents[2]
DOCS = sorted([ROOT / "README.md", *(ROOT / "docs").glob("*.md")])
PARSER = build_parser()
COMMANDS = next(a for a in PARSER._actions if a.__class__.__name__ == "_SubParsersAction").choices
#: An option as the docs write it (``--train-cycles``, ``--step=0.5``).
OPTION = re.compile(r"(?<![\w-])(--[a-z][\w-]*)")
NUMBER_WORDS = {w: i for i, w in enumerate("zero one two three four five six seven eight nine ten".split())}


def options(command: str) -> set[str]:
    """The option strings of ``command``'s parser."""
    return {s for a in COMMANDS[command]._actions for s in a.option_strings}


def default(command: str, dest: str):
    """The parser default of ``command``'s option ``dest``."""
    return COMMANDS[command].get_default(dest)


def help_text(command: str) -> str:
    """``command``'s ``--help``, as one text (lines joined)."""
    return " ".join(COMMANDS[command].format_help().split())


def _spans(text: str):
    """The code of a markdown text: the lines of its code blocks (a ``\\`` continuation joined,
    a ``#`` comment cut), then its inline code spans."""
    text = re.sub(r"\\\n\s*", " ", text)
    blocks = re.compile(r"```\w*\n(.*?)```", re.S)
    for block in blocks.findall(text):
        for line in block.splitlines():
            yield line.split(" #", 1)[0]
    yield from re.findall(r"`([^`\n]+)`", blocks.sub("", text))


def documented_options(text: str) -> list[tuple[str, str]]:
    """``(command, option)`` of every option the code of ``text`` gives a command: in
    ``crankpress CMD ... --opt`` (up to a pipe, ``&&``, ``;`` or the next ``crankpress``) and in
    an inline span that starts with the command (``train --prior lagged``)."""
    cmd = "|".join(sorted(map(re.escape, COMMANDS), key=len, reverse=True))
    found = []
    for span in _spans(text):
        for m in re.finditer(rf"crankpress\s+({cmd})(?=\s)(.*)", span):
            rest = re.split(r"\s(?:\||&&|;|>)\s|crankpress\s", m.group(2))[0]
            found += [(m.group(1), opt) for opt in OPTION.findall(rest)]
        m = re.match(rf"({cmd})\s+(.*)", span)
        if m:
            found += [(m.group(1), opt) for opt in OPTION.findall(m.group(2))]
    return found


def test_every_option_the_docs_give_a_command_is_one_of_its_options():
    seen, wrong = 0, []
    for doc in DOCS:
        text = doc.read_text()
        own = set(re.findall(r"Option\(\"(--[\w-]+)\"", text))  # a source the page defines (importing.md)
        for command, opt in documented_options(text):
            seen += 1
            if opt not in options(command) and opt not in own:
                wrong.append(f"{doc.relative_to(ROOT)}: `crankpress {command} ... {opt}`: {command} has no {opt}")
    assert seen > 100, seen  # the docs' commands were found
    assert not wrong, "\n".join(wrong)


def test_a_wrong_option_is_found():
    text = "Run\n\n```sh\ncrankpress train p.mcap --no-such-option 3 \\\n    --epochs 5\n```\nor `process --stepp 1`."
    found = documented_options(text)
    assert ("train", "--no-such-option") in found and ("train", "--epochs") in found
    assert ("process", "--stepp") in found and "--stepp" not in options("process")


def _baselines() -> int:
    """The baselines `train` scores beside RAGD with its default inputs."""
    from crankpress.model.estimator import EstimatorKind
    from crankpress.model.narx import NarxConfig
    from crankpress.model.ragd import RagdConfig
    from crankpress.model.workflow import default_estimators

    est = default_estimators(default("train", "inputs"), narx=NarxConfig(), ragd=RagdConfig(), theta0_deg=-120.0,
                             step_deg=1.0)
    return len([k for k in est if k is not EstimatorKind.RAGD])


def _split(i: int) -> int:
    """Train's default split when the recording holds it: training, validation cycles, gap."""
    from crankpress.model.workflow import DEFAULT_SPLIT

    return DEFAULT_SPLIT[i]


def _split_needs() -> int:
    """The usable cycles a recording needs for the default split (with its test cycles)."""
    from crankpress.model.workflow import DEFAULT_SPLIT, MIN_TEST_CYCLES

    return sum(DEFAULT_SPLIT) + MIN_TEST_CYCLES


def _kinematics_step_deg(teeth: int) -> float:
    from crankpress.process.tooth_map import kinematics_step_deg

    return kinematics_step_deg(teeth)


def _order_filter_samples() -> float:
    from crankpress.process.order_filter import ORDER_FILTER_CUTOFF_ORDER

    return 2 * ORDER_FILTER_CUTOFF_ORDER


def _ragd(field: str):
    from crankpress.model.ragd import RagdConfig

    return getattr(RagdConfig(), field)


def _narx(field: str):
    from crankpress.model.narx import NarxConfig

    return getattr(NarxConfig(), field)


def _recorder(parameter: str):
    from crankpress.recording.recorder import Recorder

    return inspect.signature(Recorder).parameters[parameter].default


def _text_table(name: str):
    from crankpress.acquire import text_table

    return getattr(text_table, name)


def _source_option(source: str, flag: str):
    from crankpress.acquire.sources import source_class

    cls = source_class(source)
    return next(o for o in cls.options if o.flag == flag).default


#: (document, pattern whose groups are the stated figures, the values in the code): each a claim
#: the docs make about the command line. A document ``CMD --help`` is that command's help.
CLAIMS: list[tuple[str, str, Callable[[], tuple]]] = [
    ("docs/tutorial.md", r"trained fully recurrently by RAGD on the first (\d+) cycles \(in rotating blocks of "
     r"(\d+)\); the next (\d+) choose the best epoch, and the remaining cycles after a gap of (\d+)",
     lambda: (_split(0), default("train", "block_cycles"), _split(1),
              _split(2))),
    ("docs/tutorial.md", r"score it beside (\w+) baselines", lambda: (_baselines(),)),
    ("train --help", r"score the model beside (\w+) baselines", lambda: (_baselines(),)),
    ("train --help", r"--epochs EPOCHS .*?\(default (\d+)\)", lambda: (default("train", "epochs"),)),
    ("docs/model.md", r"`RagdConfig` defaults to (\d+) epochs, like the CLI",
     lambda: (_ragd("n_epochs"),) if _ragd("n_epochs") == default("train", "epochs") else ("differ",)),
    ("docs/model.md", r"trains RAGD and the (\w+) baselines", lambda: (_baselines(),)),
    ("docs/model.md", r"The defaults follow `crankpress study` \(docs/results.md\): on a recording of (\d+) usable "
     r"cycles or more \(a shorter one: below\), (\d+) training cycles presented"
     r" in rotating blocks of (\d+) \(`--schedule (\w+) --block-cycles (\d+)`\), (\d+) validation cycles that choose "
     r"the epoch, (\d+) cycles left out, the rest is the unseen test set; (\d+) epochs, mu = ([\d.]+), alpha = "
     r"([\d.]+), (\d+) hidden, delays (\d+)/(\d+)",
     lambda: (_split_needs(), _split(0), default("train", "block_cycles"), default("train", "schedule"),
              default("train", "block_cycles"), _split(1), _split(2),
              default("train", "epochs"), default("train", "mu"), _ragd("alpha_v"), default("train", "hidden"),
              default("train", "input_delay"), default("train", "output_delay"))),
    ("docs/method.md", r"The default \(`RagdConfig`, `crankpress train`, `crankpress study`\) is (\d+) epochs over "
     r"(\d+) training cycles presented in rotating blocks of (\d+) \(`block_schedule = \"(\w+)\"`\); the next (\d+) "
     r"cycles choose the epoch, (\d+) more are left out",
     lambda: (default("train", "epochs"), _split(0), _ragd("cycles_per_epoch"),
              _ragd("block_schedule"), _split(1), _split(2))),
    ("docs/architecture.md", r"train` defaults to (\d+) training cycles presented in rotating blocks of (\d+) "
     r"\((\d+) epochs\)",
     lambda: (_split(0), default("train", "block_cycles"), default("train", "epochs"))),
    ("docs/processing.md", r"at every grid angle `j \* step` \(default (\d+) deg\)",
     lambda: (default("process", "step"),)),
    ("docs/viewer.md", r"all grids are (\d+) deg by default", lambda: (default("process", "step"),)),
    ("process --help", r"--step STEP .*?\(default ([\d.]+)\)", lambda: (default("process", "step"),)),
    ("docs/processing.md", r"kinematics_step ─► CrankGrid \((\d+) deg\)", lambda: (_kinematics_step_deg(60),)),
    ("process --help", r"more than (\d+) samples a revolution \((\d+) deg on a 60-2 wheel, (\d+) on a 36-1\)",
     lambda: (_order_filter_samples(), _kinematics_step_deg(60), _kinematics_step_deg(36))),
    ("docs/importing.md", r"`--idle-timeout` s without a frame \(default (\d+)\)",
     lambda: (_source_option("can", "--idle-timeout"),)),
    ("docs/importing.md", r"`--bus-channel` names the raw-frame topic \(`/raw/can/<name>`, default `(\w+)`\)",
     lambda: (default("import", "bus_channel"),)),
    ("docs/importing.md", r"\| `chunk_bytes` \| text read per block, (\d+) to (\d+) bytes [^|]*\| (\d+) \|",
     lambda: (_text_table("MIN_CHUNK_BYTES"), _text_table("MAX_CHUNK_BYTES"), _text_table("CHUNK_BYTES"))),
    ("docs/architecture.md", r"zstd chunks <= (\d+) s", lambda: (_recorder("chunk_s"),)),
    ("README.md", r"last complete chunk \(at most about (\d+) s of data is lost\)", lambda: (_recorder("chunk_s"),)),
    ("docs/recording-format.md", r"each holding at most about (\d+) s of log time \(and at most (\d+) MiB",
     lambda: (_recorder("chunk_s"), _recorder("max_chunk_bytes") / 2**20)),
]


def _document(name: str) -> str:
    if name.endswith(" --help"):
        return help_text(name.split()[0])
    return " ".join((ROOT / name).read_text().split())


def _same(stated: str, value) -> bool:
    if isinstance(value, str):
        return stated == value
    number = NUMBER_WORDS.get(stated.lower())
    return float(stated if number is None else number) == pytest.approx(float(value), rel=1e-12)


@pytest.mark.parametrize("doc, pattern, code", CLAIMS, ids=[f"{c[0]}: {c[1][:40]}" for c in CLAIMS])
def test_the_figures_the_docs_state_are_the_codes(doc, pattern, code):
    m = re.search(pattern, _document(doc))
    assert m is not None, f"{doc}: the claim /{pattern}/ is no longer there; update CLAIMS with the docs"
    values = code()
    assert len(values) == len(m.groups())
    wrong = [f"{stated!r} where the code has {value!r}" for stated, value in zip(m.groups(), values, strict=True)
             if not _same(stated, value)]
    assert not wrong, f"{doc}: {m.group(0)!r}: " + "; ".join(wrong)


def test_the_typical_session_of_help_names_the_readmes_files():
    """``crankpress --help``'s session and the README's tour name the same files."""
    readme = (ROOT / "README.md").read_text()
    named = set(re.findall(r"recordings/[\w.]+\.(?:mcap|json)", DESCRIPTION))
    assert len(named) >= 4, named
    assert {f for f in named if f not in readme} == set()
