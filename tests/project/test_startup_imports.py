"""What the command line imports before it does any work (docs/architecture.md, "Start-up").

Each case runs in a fresh interpreter and lists ``sys.modules`` after building a parser or
printing a ``--help``: none of the heavy libraries may be among them, so that ``crankpress
--help`` and every ``crankpress COMMAND --help`` start at once; a command imports them in its
``run_*`` function. Every entry of ``COMMAND_MODULES`` is checked, also those added later. The
times themselves are measured by bench/bench_cli.py, not here.
"""

import argparse
import json
import subprocess
import sys

import pytest

from crankpress.cli import COMMAND_MODULES, build_parser

#: Libraries no parser and no ``--help`` may import (each a second or a good part of one).
HEAVY = ("scipy", "numba", "llvmlite", "crankpress.model", "rerun", "matplotlib", "nptdms", "can", "cantools",
         "dask", "distributed", "pyarrow", "asammdf", "pandas")


def modules_after(code: str) -> set[str]:
    """``sys.modules`` of a fresh interpreter after running ``code``."""
    script = f"import json, sys\n{code}\nprint(json.dumps(sorted(sys.modules)))"
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True, timeout=120)
    return set(json.loads(out.stdout.splitlines()[-1]))


def heavy_in(modules: set[str], heavy: tuple[str, ...] = HEAVY) -> list[str]:
    """The entries of ``heavy`` that are in ``modules`` (a package counts with any of its modules)."""
    return [h for h in heavy if any(m == h or m.startswith(h + ".") for m in modules)]


def help_of(argv: list[str], says: str = "usage: crankpress") -> str:
    """Code that runs ``crankpress ARGV`` (a ``--help``) through ``main`` and fails unless it printed ``says``."""
    return ("import contextlib, io\nfrom crankpress.cli import main\nout = io.StringIO()\n"
            "with contextlib.redirect_stdout(out):\n"
            f"    try:\n        main({argv!r})\n    except SystemExit:\n        pass\n"
            f"assert {says!r} in out.getvalue(), out.getvalue()")


def test_the_full_parser_imports_no_heavy_library():
    assert heavy_in(modules_after("from crankpress.cli import build_parser\nbuild_parser()")) == []


def test_crankpress_help_imports_not_even_numpy():
    """``crankpress --help`` builds the parser with ``later``: the sources' options (and numpy) wait."""
    modules = modules_after(help_of(["--help"]))
    assert heavy_in(modules, (*HEAVY, "numpy")) == []
    assert "argparse" in modules  # the case ran


def test_crankpress_version_builds_no_parser():
    assert heavy_in(modules_after(help_of(["--version"], "crankpress ")), (*HEAVY, "numpy", "argparse")) == []


@pytest.mark.parametrize("command", sorted(COMMAND_MODULES))
def test_a_commands_help_imports_no_heavy_library(command):
    """``main`` builds the parser of that command alone (``build_parser(command)``) and prints its help."""
    assert heavy_in(modules_after(help_of([command, "--help"]))) == []


@pytest.mark.parametrize("argv", [["record", "--rpm", "1200", "--cycles", "3", "-o", "x.mcap"],
                                  ["import", "run.csv", "--map", "m.toml", "--rpm", "900"],
                                  ["info", "x.mcap"]])
def test_the_later_parser_parses_a_command_as_the_full_one(argv):
    """A command parsed by the ``crankpress --help`` parser gets its deferred options first."""
    assert vars(build_parser(later=True).parse_args(argv)) == vars(build_parser().parse_args(argv))


def test_the_later_parser_leaves_out_only_the_deferred_options():
    def options(parser):
        sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
        return {name: {s for a in p._actions for s in a.option_strings} for name, p in sub.choices.items()}

    full, later = options(build_parser()), options(build_parser(later=True))
    assert full.keys() == later.keys()
    assert {name for name in full if full[name] != later[name]} == {"record", "import"}
    assert "--rpm" in full["record"] and "--rpm" not in later["record"]


def test_a_job_without_a_viewer_does_not_import_rerun():
    """``process``, ``train``, ``predict`` ... with the default ``--viewer none`` open no viewer and import
    no rerun (a second of a short file's processing)."""
    modules = modules_after("import argparse\nfrom crankpress.cli.viewer import open_job_viewer\n"
                            "assert open_job_viewer(argparse.Namespace(viewer=['none']), 'x') is None")
    assert heavy_in(modules, ("rerun",)) == []


def test_info_of_a_recording_imports_no_processing_chain():
    """``crankpress info`` reads a recording and describes it: the chain's scipy and numba stay out
    (process/offline.py imports them in the functions that run the chain)."""
    from pathlib import Path

    golden = Path(__file__).resolve().parents[2] / "recordings" / "golden" / "sim_v1.mcap"
    modules = modules_after(help_of(["info", str(golden)], "sim_v1.mcap"))
    assert "crankpress.process.offline" in modules  # the case ran through the descriptions
    assert heavy_in(modules, ("scipy", "numba", "crankpress.process.pipeline")) == []
