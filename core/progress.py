"""How a long job shows that it works, one rule for every command.

* :func:`bar_shown` - the rule: a progress bar is drawn on stderr when stderr is a terminal and
  ``-q/--quiet`` was not given; never into a pipe, a log file or a test's captured output.
* :func:`bar` - the bar itself (tqdm): one look for every command, in seconds of data
  (``unit="s"``) or in counts (epochs, cycles, files).
* :func:`track_data` - a stream of blocks, unchanged, advancing a bar by their ``time_s``.
* :func:`starting` - the line a command prints before its slow imports and work, so that it
  says what it does within a moment of being started.
* :func:`announce_compiling` - a one-line notice on stderr when numba starts compiling a kernel
  that its on-disk cache does not hold yet (the first run on a machine), once per command.
"""

from __future__ import annotations

import sys
from collections.abc import Iterable, Iterator, Sequence
from typing import Any, TextIO, TypeVar

__all__ = ["bar_shown", "bar", "track_data", "starting", "files_phrase", "announce_compiling", "compile_notice",
           "BAR_COLUMNS"]

#: The widest a bar is drawn, in characters (the widest line a command prints).
BAR_COLUMNS = 100

#: Look of a bar in seconds of data: ``processing x.mcap:  45%|####   | 3.2/7.2 s [00:02<00:02]``.
_DATA_FORMAT = "{desc}: {percentage:3.0f}%|{bar}| {n:.1f}/{total:.1f} s [{elapsed}<{remaining}]"
#: Look of a bar in seconds of data of unknown length (a live source): ``recording x.mcap: 3.2 s [00:03]``.
_OPEN_DATA_FORMAT = "{desc}: {n:.1f} s [{elapsed}]"
#: Look of a bar in counts: ``training RAGD:  40%|####    | 40/100 epochs [00:10<00:15, val=0.21]``.
_COUNT_FORMAT = "{desc}: {percentage:3.0f}%|{bar}| {n_fmt}/{total_fmt} {unit} [{elapsed}<{remaining}{postfix}]"


def bar_shown(quiet: bool = False, stream: TextIO | None = None) -> bool:
    """Whether a progress bar is drawn: not ``quiet`` and ``stream`` (default: stderr) is a terminal."""
    stream = sys.stderr if stream is None else stream
    if quiet or stream is None:
        return False
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):  # no isatty, or closed
        return False


def bar(total: float | None, desc: str, unit: str = "s", *, quiet: bool = False, stream: TextIO | None = None,
        leave: bool = True) -> Any:
    """A tqdm progress bar on ``stream`` (default stderr), drawn by the rule of :func:`bar_shown`.

    ``unit="s"``: ``total`` seconds of data (``None``: not known, the seconds are counted
    without a percentage); any other unit (``"epochs"``, ``"cycles"``): a count. The bar is at
    most :data:`BAR_COLUMNS` wide. Use it as a context manager or call ``close()``.
    """
    from tqdm import tqdm

    stream = sys.stderr if stream is None else stream
    if unit == "s":
        fmt = _DATA_FORMAT if total else _OPEN_DATA_FORMAT
        total = round(total, 1) if total else None
    else:
        fmt = _COUNT_FORMAT
    return tqdm(total=total, desc=desc, unit=unit, file=stream, disable=not bar_shown(quiet, stream), leave=leave,
                bar_format=fmt, dynamic_ncols=False, ncols=BAR_COLUMNS, mininterval=0.2)


T = TypeVar("T")


def track_data(blocks: Iterable[T], progress: Any, every_s: float = 0.1) -> Iterator[T]:
    """``blocks`` unchanged, advancing ``progress`` (a :func:`bar` in seconds of data) to each
    block's ``time_s`` (a block without one leaves it) every ``every_s`` seconds of data, and to
    its total at the end."""
    shown = float(progress.n)
    for block in blocks:
        target = round(float(getattr(block, "time_s", shown)), 1)
        if progress.total:
            target = min(target, progress.total)
        if target - shown >= every_s:
            progress.update(target - shown)
            shown = target
        yield block
    if progress.total and progress.total > shown:
        progress.update(progress.total - shown)


def starting(line: str, compiles: bool = True) -> None:
    """Print ``line`` at once (flushed, on stdout): what the command is about to do, before the
    imports and the first kernels that make its start slow; with ``compiles`` (a command that
    runs numba kernels), arm :func:`announce_compiling` and start numba without importing
    scipy.linalg (:func:`crankpress.numba_start.defer_blas_probe`). A long line is wrapped
    (:func:`crankpress.wording.fit`)."""
    from .wording import fit

    print(fit(line), flush=True)
    if compiles:
        from .numba_start import defer_blas_probe

        defer_blas_probe()
        announce_compiling()


def files_phrase(paths: Sequence[object], noun: str = "recording") -> str:
    """The inputs of a command in its first line: the one path, or their count (``4 recordings``)."""
    from .wording import plural

    return str(paths[0]) if len(paths) == 1 else plural(len(paths), noun)


#: The kernels of each stage (the package below ``crankpress.``) as the compile notice names
#: them, and how long numba takes to compile those a command uses on a 2-core machine, s
#: (measured with an empty cache: the simulator 8-14 s, an encoder recording's processing
#: 65 s, training with its baselines 30 s).
COMPILE_S = {"acquire": ("acquisition", 10.0), "process": ("processing", 60.0), "model": ("model", 30.0)}


def compile_notice(stage: str) -> str:
    """The line :func:`announce_compiling` prints for the kernels of ``stage`` (a key of
    :data:`COMPILE_S`), their time said as an estimate (``about 60 s``); at most 100 characters."""
    what, about_s = COMPILE_S[stage]
    about = f"{max(5, round(about_s / 5) * 5):.0f} s" if about_s < 90 else f"{round(about_s / 60)} min"
    return f"note: compiling the {what} kernels once, about {about} (`crankpress warm` does it ahead)"


#: The stream :func:`announce_compiling` writes to (``[]``: not armed) and the stages it has named.
_notice: list[Any] = []
_named: set[str] = set()


def announce_compiling(stream: TextIO | None = None) -> None:
    """From now on, print :func:`compile_notice` on ``stream`` (default stderr) when numba
    starts to compile a kernel of a stage whose notice was not printed yet, once per stage.

    numba compiles only when its on-disk cache (beside the sources, or under
    ``NUMBA_CACHE_DIR``) holds no valid entry for the kernel and its argument types, and then
    emits its ``numba:compile`` event: the notice follows the cache exactly, not a guess from
    its files, and a warm cache (:func:`crankpress.cli.warm`) prints none. A later call arms it
    again (the next command run in the same process)."""
    from numba.core import event

    first = not _notice
    _notice[:] = [stream]
    _named.clear()
    if not first:
        return

    class _FirstCompile(event.Listener):  # type: ignore[misc]  # numba is not followed by mypy
        def on_start(self, ev: Any) -> None:
            dispatcher = (ev.data or {}).get("dispatcher")
            module = getattr(getattr(dispatcher, "py_func", None), "__module__", "") or ""
            parts = module.split(".")
            stage = parts[1] if len(parts) > 1 and parts[0] == "crankpress" else None
            if _notice and stage in COMPILE_S and stage not in _named:  # numba's own helpers: within ours
                _named.add(stage)
                from tqdm import tqdm

                tqdm.write(compile_notice(stage), file=_notice[0] or sys.stderr)

        def on_end(self, ev: Any) -> None:
            pass

    event.register("numba:compile", _FirstCompile())
