"""``crankpress warm``: compile every numba kernel the commands use, ahead of the first real run.

numba compiles a kernel the first time it is called with given argument types and keeps the
machine code in its on-disk cache (``__pycache__`` beside the sources, or ``NUMBA_CACHE_DIR``);
every kernel of crankpress is ``cache=True``. ``warm`` runs the commands themselves on a small
simulated test bed in a temporary folder (a coast-down, a fired and a motored test point, a
60-2 and a 36-2-1 tooth wheel, tooth times over CAN, the polytropic and two-point pegging, a one-cylinder engine,
a model of a few epochs), so that exactly the kernels and argument types a real run uses are
compiled; ``make`` runs it after installing and after an update of a kernel's module. The same
runs leave the filter designs of ``process`` and ``tdc`` in the design cache
(:mod:`crankpress.process.design_cache`), so that they start without importing scipy.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import os
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from .options import add_command, add_quiet

__all__ = ["add_warm", "run_warm", "warm_steps", "package_kernels", "compile_volts_variants", "warm_sampled_edges",
           "COMMANDS"]

#: How long ``warm`` takes with an empty cache on a 2-core machine, s (what it says it will take):
#: 84 s measured in a fresh clone's `make` (CI), more on a loaded machine.
WARM_S = 90.0


def add_warm(sub: argparse._SubParsersAction) -> None:
    p = add_command(
        sub, "warm", run_warm,
        help="compile every numba kernel ahead, so that the first record/process/train does not wait",
        description=(
            "Compile the numba kernels of record, calibrate, process, tdc, train, predict and evaluate "
            "by running those commands on a small simulated test bed in a temporary folder, and keep "
            "them in numba's on-disk cache (beside the sources, or under NUMBA_CACHE_DIR), and the filter "
            "designs of process and tdc in crankpress's cache folder (CRANKPRESS_CACHE_DIR, else "
            "$XDG_CACHE_HOME/crankpress or ~/.cache/crankpress). A first run "
            "on a new machine (or after an update) then loads them instead of compiling for a minute; "
            "`make` runs it once after installing. With a warm cache it only checks them (a few seconds "
            "per command)."
        ),
        epilog="example:\n  crankpress warm",
    )
    add_quiet(p)


#: The simulated test bed of the one-cylinder steps (``one.toml`` in the folder of :func:`warm_steps`):
#: a cylinder count and channel set other than 3 + manifold take other kernels (and no manifold, other pegging).
ONE_CYLINDER_TOML = '[engine]\nn_cylinders = 1\nfiring_tdc_deg = [0.0]\n\n[adc]\nchannels = ["p_cyl1"]\n'


def warm_steps(folder: Path) -> list[tuple[str, list[str]]]:
    """``(label, argv)`` of the commands ``warm`` runs, in order, writing into ``folder``: every
    kernel a command of the README's tour and of docs/tutorial.md uses is called by one of them."""
    d = str(folder)
    return [
        ("record a coast-down", ["record", "--coast-down", "-o", f"{d}/coast.mcap"]),
        ("calibrate", ["calibrate", f"{d}/coast.mcap", "-o", f"{d}/encoder.json"]),
        ("record a test point", ["record", "--rpm", "1000", "--load", "10", "--cycles", "40",
                                 "-o", f"{d}/fired.mcap"]),
        ("process", ["process", f"{d}/fired.mcap", "--encoder", f"{d}/encoder.json", "-o", f"{d}/fired_p.mcap"]),
        ("record motored cycles", ["record", "--motored", "--rpm", "1000", "--cycles", "20",
                                   "-o", f"{d}/motored.mcap"]),
        ("tdc", ["tdc", f"{d}/motored.mcap", "--encoder", f"{d}/encoder.json"]),
        ("tdc --fired", ["tdc", f"{d}/fired.mcap", "--encoder", f"{d}/encoder.json", "--fired"]),
        ("record a tooth wheel", ["record", "--source", "sim-teeth", "--cycles", "20", "-o", f"{d}/teeth.mcap"]),
        ("process a tooth wheel", ["process", f"{d}/teeth.mcap", "-o", f"{d}/teeth_p.mcap"]),
        # the other common crank-wheel family (36-1, 36-2, 36-2-1, 36-2-2-2 share a 10 deg pitch, so its filter designs)
        ("record a 36-2-1 wheel", ["record", "--source", "sim-teeth", "--crank-wheel", "36-2-1", "--cycles", "12",
                                   "-o", f"{d}/teeth36.mcap"]),
        ("process a 36-2-1 wheel", ["process", f"{d}/teeth36.mcap", "-o", f"{d}/teeth36_p.mcap"]),
        ("record tooth times over CAN", ["record", "--source", "sim-teeth", "--can", "--cycles", "12",
                                         "-o", f"{d}/teeth_can.mcap"]),
        ("process tooth times over CAN", ["process", f"{d}/teeth_can.mcap", "-o", f"{d}/teeth_can_p.mcap"]),
        ("process, polytropic pegging", ["process", f"{d}/fired.mcap", "--pegging", "polytropic",
                                         "-o", f"{d}/fired_poly.mcap"]),
        ("process, two-point pegging", ["process", f"{d}/fired.mcap", "--pegging", "two_point",
                                        "-o", f"{d}/fired_2pt.mcap"]),
        ("record one cylinder", ["record", "--config", f"{d}/one.toml", "--cycles", "20", "-o", f"{d}/one.mcap"]),
        ("process one cylinder", ["process", f"{d}/one.mcap", "-o", f"{d}/one_p.mcap"]),
        ("train", ["train", f"{d}/fired_p.mcap", "-o", f"{d}/model", "--epochs", "2", "--train-cycles", "10",
                   "--val-cycles", "5", "--gap", "0"]),
        ("predict", ["predict", "--model", f"{d}/model.json", f"{d}/fired_p.mcap", "-o", f"{d}/pred.mcap"]),
        ("evaluate", ["evaluate", "--model", f"{d}/model.json", f"{d}/fired_p.mcap"]),
    ]


def package_kernels() -> list[Any]:
    """Every numba dispatcher (``@njit`` kernel) of crankpress's stages (acquire, process, model),
    their modules imported (each must be ``cache=True`` for ``warm`` to keep it)."""
    import importlib
    import pkgutil

    from numba.core.registry import CPUDispatcher

    found: dict[int, Any] = {}
    for package in ("acquire", "process", "model"):
        root = importlib.import_module(f"crankpress.{package}")
        for info in pkgutil.walk_packages(root.__path__, f"crankpress.{package}."):
            if info.name.endswith("nidaqmx_source"):  # needs the NI driver's package to import
                continue
            module = importlib.import_module(info.name)
            for value in vars(module).values():
                if isinstance(value, CPUDispatcher) and value.py_func.__module__ == info.name:
                    found[id(value)] = value
    return list(found.values())


def warm_sampled_edges() -> None:
    """Call the edge finders of an import of sampled encoder signals (a scope's or a CSV export's
    pulses, ``acquire/sampled_edges.py``) once, on a short sine: their kernels are compiled too."""
    import numpy as np

    from ..acquire.sampled_edges import extract_edges, extract_edges_auto

    x = np.sin(np.arange(2000) * 0.06)
    extract_edges(x, 1e5, -0.5, 0.5)
    extract_edges_auto(x, 1e5)


def compile_volts_variants(kernels: list[Any]) -> int:
    """Compile, beside each signature with int16 arrays (ADC codes) that ``kernels`` were called
    with in this process, the same signature with float64 arrays: a CSV or scope export's
    pressures are imported as volts. Returns the number of signatures compiled or loaded."""
    from numba.core import types

    done = 0
    for kernel in kernels:
        for sig in list(kernel.signatures):
            if any(isinstance(a, types.Array) and a.dtype == types.int16 for a in sig):
                kernel.compile(tuple(a.copy(dtype=types.float64) if isinstance(a, types.Array) and
                                     a.dtype == types.int16 else a for a in sig))
                done += 1
    return done


def cache_location() -> str:
    """Where numba keeps the compiled kernels: ``NUMBA_CACHE_DIR``, else beside the sources."""
    where = os.environ.get("NUMBA_CACHE_DIR")
    return where if where else "the __pycache__ folders beside crankpress's sources"


@contextlib.contextmanager
def _captured() -> Iterator[tuple[io.StringIO, io.StringIO]]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        yield out, err


def run_warm(args: argparse.Namespace) -> int:
    import tempfile

    from ..process import design_cache
    from ..progress import bar
    from ..wording import seconds
    from . import main

    print("compiling the numba kernels of record, calibrate, process, tdc, train, predict and evaluate ahead",
          flush=True)
    print(f"  into {cache_location()}", flush=True)
    print(f"  and the filter designs into {design_cache.cache_folder()}", flush=True)
    print(f"  (about {seconds(WARM_S)} on 2 cores with an empty cache; a few seconds a command once cached)",
          flush=True)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="crankpress-warm-") as tmp:
        Path(tmp, "one.toml").write_text(ONE_CYLINDER_TOML)
        steps = warm_steps(Path(tmp))
        with bar(len(steps), "warming", "steps", quiet=args.quiet) as shown:
            for label, argv in steps:
                shown.set_postfix_str(label)
                with _captured() as (_, err):
                    try:
                        status = main([*argv, "-q"])
                    except SystemExit as exc:  # the step's options refused by its parser
                        status = exc.code if isinstance(exc.code, int) else 2
                if status != 0:
                    last = (err.getvalue().strip().splitlines() or ["no message"])[-1]
                    shown.close()
                    print(f"error: warm: step '{label}' (crankpress {argv[0]}) ended with status {status}: "
                          f"{last}", file=sys.stderr)
                    return 2
                shown.update(1)
    with _captured():  # the kernels' own "compiling" notes: warm is saying it already
        warm_sampled_edges()
        compile_volts_variants(package_kernels())
    print(f"warm: done in {seconds(time.perf_counter() - t0)}; the commands now start without compiling")
    return 0


COMMANDS = (add_warm,)
