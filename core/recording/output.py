"""The one way crankpress writes an output file (recordings, derived files, tables, models).

Every writer goes through :class:`AtomicOutput` (or the :func:`atomic_output` context
manager around it):

1. the output is refused, before anything is opened for writing, if it is the same file as
   any file the command reads (``os.path.samefile`` when both exist, resolved paths
   otherwise), if it exists and is not a regular file (a device, a FIFO, a socket: only
   regular files are written, with and without ``overwrite``), and if it exists without
   ``overwrite``;
2. the data goes to a temporary file in the target folder, ``.NAME.<random>.partial``,
   created exclusively (``O_EXCL``), so two writers never share one; a ``NAME`` too long
   for the file system's name limit (``PC_NAME_MAX``) is cut in the temporary name only
   (:func:`temp_name`);
3. on success it is fsynced and renamed into place: without ``overwrite`` by a hard
   link (which fails if another writer finished first: exactly one of two concurrent
   writers succeeds), with ``overwrite`` by ``os.replace`` (the old file is replaced
   only now, whole, after the input check is made once more);
4. on any failure (an exception, Ctrl-C) the temporary file is removed, or, for a live
   recording (``keep_partial_as``), kept under a name that says it is incomplete
   (``NAME.incomplete.mcap``): a failed command never leaves a file that looks complete.

A process killed outright (SIGKILL, power loss) leaves only the temporary file.

The files a command reads
-------------------------
"Any input" is the command's whole input set, not only the ``inputs`` a writer is handed:
the front door (``crankpress.cli.main``) declares, before the command starts, every file
argument of the command (its ``add_input`` arguments, a source's file options, all files of
a multi-file run) and the files those name (a model's weights and bundle files), with
:func:`reading`; a reader that resolves a further file (a mapping's ``file =`` entries)
declares it with :func:`declare_input` before the command's output is opened. :func:`check_output` and every
:class:`AtomicOutput` compare their path with that set and with their own ``inputs``, so
no output (``-o``, ``--viewer save``, a secondary output) can replace a file the command
reads; the outputs a command announces with :func:`declare_output` are refused as each
other's (``--viewer save`` naming the command's ``-o``).

What a command writes
---------------------
Every output is of one :class:`OutputKind` (a recording, a calibration table, an engine
description, ...): the kind names it in the messages ("crankpress never overwrites a
calibration table") and gives the suffix of its default name. A command that writes a file
from an input takes ``-o`` optionally; without it the output goes beside the input, named by
:func:`default_output` (``x.tdms -> x.mcap``, ``coastdown.mcap -> coastdown_encoder.json``).
A default that exists is refused like any existing output unless ``--overwrite``.

Examples
--------
>>> import tempfile
>>> from pathlib import Path
>>> d = Path(tempfile.mkdtemp())
>>> with atomic_output(d / "table.json") as tmp:
...     _ = tmp.write_text("{}")
>>> sorted(p.name for p in d.iterdir())
['table.json']
>>> try:
...     with atomic_output(d / "table.json", inputs=[d / "table.json"], overwrite=True) as tmp:
...         pass
... except OutputIsInputError as exc:
...     print(str(exc).replace(str(d), "D").split(";")[0])
output D/table.json is the input D/table.json
"""

from __future__ import annotations

import contextlib
import enum
import errno
import os
import re
import stat
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path

__all__ = ["OutputKind", "default_output", "OutputExistsError", "OutputIsInputError", "NotARegularFileError",
           "AtomicOutput", "atomic_output",
           "atomic_outputs", "check_output", "check_other_output", "declare_input", "declare_output",
           "command_inputs", "incomplete_path", "not_regular", "reading", "temp_name"]


class OutputKind(enum.Enum):
    """What a command writes: the words its messages name it by, and its file suffix."""

    RECORDING = ("a recording", ".mcap")
    CALIBRATION = ("a calibration table", ".json")
    ENGINE = ("an engine description", ".toml")
    SIM_CONFIG = ("a simulator configuration", ".toml")
    MODEL = ("a model", ".json")
    RERUN = ("a Rerun recording", ".rrd")
    IMAGE = ("an image", ".png")
    REPORT = ("a study report", ".md")
    RESULTS = ("the demo's results", ".json")
    DBC = ("a CAN database", ".dbc")
    CAN_LOG = ("a CAN log", ".asc")
    PARQUET = ("a Parquet table", ".parquet")
    CSV = ("a CSV table", ".csv")
    MDF4 = ("an MDF4 file", ".mf4")
    XLSX = ("an Excel workbook", ".xlsx")

    def __init__(self, words: str, suffix: str) -> None:
        self.words = words
        self.suffix = suffix

    def __str__(self) -> str:
        return self.words

    def __format__(self, spec: str) -> str:
        return format(self.words, spec)


#: The tags of the derived recordings' default names (:func:`default_output`): ``run.mcap`` ->
#: ``run_processed.mcap`` (``crankpress process``, ``batch``); ``predict`` of that: ``run_processed_pred.mcap``
#: (``batch --model``: ``run_pred.mcap``).
PROCESSED_TAG, PREDICTED_TAG = "_processed", "_pred"

#: A temporary file's name (:func:`temp_name`): ``[.]NAME.<8 hex digits>.partial``.
_PARTIAL_NAME = re.compile(r"^\.?(?P<name>.+)\.[0-9a-f]{8}\.partial$")


def default_output(source: str | Path, kind: OutputKind, tag: str = "") -> Path:
    """The output of ``kind`` a command writes from ``source`` when no ``-o`` is given: beside
    it, its stem, ``tag`` and the kind's suffix (``run.mcap``, RECORDING, ``"_processed"`` ->
    ``run_processed.mcap``; ``x.tdms``, RECORDING -> ``x.mcap``). The temporary file a killed
    writer left (``run.mcap.1a2b3c4d.partial``) counts as the file it was to become.

    Examples
    --------
    >>> default_output("rec/coastdown.mcap", OutputKind.CALIBRATION, "_encoder").as_posix()
    'rec/coastdown_encoder.json'
    >>> default_output("rec/run.mcap.0badf00d.partial", OutputKind.RECORDING, "_recovered").as_posix()
    'rec/run_recovered.mcap'
    """
    source = Path(source)
    partial = _PARTIAL_NAME.match(source.name)
    if partial is not None:
        source = source.with_name(partial.group("name"))
    return source.with_name(f"{source.stem}{tag}{kind.suffix}")


class OutputExistsError(FileExistsError):
    """The output exists (and ``--overwrite`` was not given), or another writer finished it first."""


class OutputIsInputError(ValueError):
    """The output is the same file as one of the command's inputs."""


class OutputFolderError(ValueError):
    """The output's folder cannot be made: a file of that name is in the way."""


class NotARegularFileError(ValueError):
    """The output exists and is a device, a FIFO or a socket: crankpress writes only regular files."""


#: The running command's input set (module doc, "The files a command reads").
_INPUTS: list[Path] = []
#: The outputs the running command announced (:func:`declare_output`), as ``(path, what)``.
_OUTPUTS: list[tuple[Path, str]] = []
#: How many :func:`reading` scopes are open (0: a library call, no input set is kept).
_SCOPES = 0
#: The outputs the running command has put in place, whole (:meth:`AtomicOutput.commit`).
_COMMITTED: list[Path] = []
#: Those of the last command whose :func:`reading` scope ended (:func:`committed_outputs`).
_LAST_COMMITTED: list[Path] = []


@contextlib.contextmanager
def reading(paths: Iterable[str | Path | None] = ()) -> Iterator[None]:
    """The scope of one command: its input set is ``paths`` (more may be declared inside),
    and is emptied again on exit, with the announced outputs."""
    global _SCOPES
    saved = list(_INPUTS), list(_OUTPUTS), list(_COMMITTED)
    _INPUTS[:] = []
    _OUTPUTS[:] = []
    _COMMITTED[:] = []
    _SCOPES += 1
    declare_input(*paths)
    try:
        yield
    finally:
        _SCOPES -= 1
        _LAST_COMMITTED[:] = _COMMITTED
        _INPUTS[:], _OUTPUTS[:], _COMMITTED[:] = saved


def declare_input(*paths: str | Path | None) -> None:
    """Add files the running command reads to its input set (``None`` is skipped; outside
    :func:`reading`, a library call, nothing is kept)."""
    if not _SCOPES:
        return
    for p in paths:
        if p is not None and Path(p) not in _INPUTS:
            _INPUTS.append(Path(p))


def command_inputs() -> tuple[Path, ...]:
    """The running command's input set (empty outside :func:`reading`)."""
    return tuple(_INPUTS)


def take_committed_outputs() -> tuple[Path, ...]:
    """The outputs the last command (its :func:`reading` scope) put in place whole, once (then
    forgotten): a signal that came after them leaves them, complete, while the unfinished ones
    are removed."""
    taken = tuple(_LAST_COMMITTED)
    _LAST_COMMITTED.clear()
    return taken


def declare_output(path: str | Path, what: str) -> None:
    """Announce an output of the running command (its ``-o``, a companion file), so that
    another of its outputs (``--viewer save``) naming the same file is refused (inside
    :func:`reading` only)."""
    if not _SCOPES:
        return
    _OUTPUTS.append((Path(path), what))


def not_regular(path: str | Path) -> str | None:
    """What ``path`` is when it exists and is neither a regular file nor a folder ("a FIFO",
    "a device", "a socket"; symbolic links followed), else None. Opens nothing."""
    try:
        mode = os.stat(path).st_mode
    except (OSError, ValueError):
        return None
    if stat.S_ISREG(mode) or stat.S_ISDIR(mode):
        return None
    if stat.S_ISFIFO(mode):
        return "a FIFO (named pipe)"
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "a device"
    return "a socket" if stat.S_ISSOCK(mode) else "not a regular file"


def temp_name(name: str, token: str, *, hidden: bool, name_max: int = 255) -> str:
    """The temporary file's name for output ``name``: ``[.]NAME.<token>.partial``, with ``NAME``
    cut from the end so that the whole fits ``name_max`` characters (the folder's
    ``PC_NAME_MAX``); it keeps the start of the name, the token keeps it unique."""
    dot = "." if hidden else ""
    room = name_max - len(dot) - len(token) - len("..partial")
    return f"{dot}{name[:max(room, 1)]}.{token}.partial"


def _name_max(folder: Path) -> int:
    try:
        return int(os.pathconf(folder, "PC_NAME_MAX"))
    except (OSError, ValueError, AttributeError):  # no pathconf (Windows), or no limit reported
        return 255


def incomplete_path(path: str | Path) -> Path:
    """``run.mcap`` -> ``run.incomplete.mcap``: where an interrupted live recording is kept."""
    path = Path(path)
    return path.with_name(f"{path.stem}.incomplete{path.suffix}")


def _same_file(a: Path, b: Path) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:  # one of them does not exist (yet)
        return a.resolve() == b.resolve()


def check_output(path: str | Path, *, inputs: Iterable[str | Path] = (), overwrite: bool = False,
                 what: OutputKind | str = "an output") -> Path:
    """Refuse ``path`` if it is one of ``inputs`` or of the command's input set, not a regular
    file, or exists without ``overwrite``; returns it as a Path.

    Raises
    ------
    OutputIsInputError
        ``path`` is the same file as an input (refused with and without ``overwrite``).
    OutputExistsError
        ``path`` exists and not ``overwrite``.
    NotARegularFileError
        ``path`` is a device, a FIFO or a socket (refused with and without ``overwrite``).
    IsADirectoryError
        ``path`` is a directory.
    """
    path = Path(path)
    _refuse_inputs(path, inputs)
    kind = not_regular(path)
    if kind is not None:
        raise NotARegularFileError(f"output {path} is {kind}, not a regular file; crankpress writes only regular "
                                   "files (choose a file name, with and without --overwrite)")
    if path.is_dir():
        raise IsADirectoryError(f"output {path} is a directory; name a file")
    if path.exists() and not overwrite:
        raise OutputExistsError(f"{path} exists; crankpress never overwrites {what} "
                                "(choose another -o name, or pass --overwrite to replace it)")
    return path


def _refuse_inputs(path: Path, inputs: Iterable[str | Path | None]) -> None:
    for inp in (*inputs, *_INPUTS):
        if inp is not None and _same_file(path, Path(inp)):
            raise OutputIsInputError(f"output {path} is the input {inp}; choose another output name "
                                     "(crankpress never writes over a file it reads, even with --overwrite)")


def check_other_output(path: str | Path, what: str) -> None:
    """Refuse ``path`` (``what``: "--viewer save") when it is an output the command announced
    with :func:`declare_output`."""
    for out, out_what in _OUTPUTS:
        if _same_file(Path(path), out):
            raise OutputIsInputError(f"{what} {path} is the command's {out_what} {out}; name another file")


class AtomicOutput:
    """One output file written through an exclusive temporary file (see the module doc).

    Parameters
    ----------
    path : str or Path
        The final file.
    inputs : iterable of paths
        The command's input files; ``path`` must be none of them.
    overwrite : bool
        Replace an existing ``path`` (only once the new file is complete).
    keep_partial_as : path, optional
        On failure keep the temporary file under this name (a live recording) instead of
        removing it; an existing file of that name gets ``.1``, ``.2``, ... before its suffix.
    what : OutputKind or str
        What the output is, for the error messages (:attr:`OutputKind.CALIBRATION`: "a calibration table").

    Use :meth:`begin` (returns the temporary path), then :meth:`commit` or :meth:`abort`.
    """

    def __init__(self, path: str | Path, *, inputs: Iterable[str | Path] = (), overwrite: bool = False,
                 keep_partial_as: str | Path | None = None, what: OutputKind | str = "an output") -> None:
        self.inputs = tuple(inputs)
        self.path = check_output(path, inputs=self.inputs, overwrite=overwrite, what=what)
        self.overwrite = overwrite
        self.keep_partial_as = Path(keep_partial_as) if keep_partial_as is not None else None
        self.what = what
        self.temp_path: Path | None = None
        self.kept_path: Path | None = None
        self.done = False

    def begin(self) -> Path:
        """Create the temporary file exclusively (the folder too, if missing); returns its path."""
        import secrets  # here, not at import: random and hashlib are 20 ms of every --help

        folder = self.path.parent
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except (FileExistsError, NotADirectoryError) as exc:  # a file where a folder of the path should be
            blocking = next((p for p in (folder, *folder.parents) if p.exists() and not p.is_dir()), exc.filename)
            raise OutputFolderError(f"{self.path}: its folder cannot be made: {blocking} is a file, not a folder; "
                                    "give the output another folder (or move that file away)") from None
        except OSError as exc:  # named by the output, not by a folder on its way
            raise type(exc)(exc.errno, f"{exc.strerror} (making the folder {exc.filename or folder})",
                            str(self.path)) from None
        hidden = self.keep_partial_as is None  # a live recording's is found after a kill
        name_max = _name_max(folder)
        while True:
            tmp = folder / temp_name(self.path.name, secrets.token_hex(4), hidden=hidden, name_max=name_max)
            try:
                fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
            except FileExistsError:
                continue
            except OSError as exc:  # named by the output, not by its temporary file
                raise type(exc)(exc.errno, f"{exc.strerror} (creating a file in {folder})", str(self.path)) from None
            os.close(fd)
            self.temp_path = tmp
            return tmp

    def commit(self) -> Path:
        """Fsync the temporary file and move it to :attr:`path`; returns the path.

        Without ``overwrite`` an output another writer finished meanwhile is kept and an
        :class:`OutputExistsError` raised (the temporary file is removed).
        """
        tmp = self.temp_path
        if tmp is None:
            raise RuntimeError(f"{self.path}: commit() without begin() (or after abort())")
        try:
            fd = os.open(tmp, os.O_RDONLY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)
            if self.overwrite:
                _refuse_inputs(self.path, self.inputs)  # a file declared read since the check
                if not_regular(self.path) is not None:
                    check_output(self.path, overwrite=True, what=self.what)
                os.replace(tmp, self.path)
            else:
                self._link_new(tmp, self.path)
        except BaseException:
            self.abort(keep=False)
            raise
        self.done = True
        if _SCOPES:
            _COMMITTED.append(self.path)
        _fsync_dir(self.path.parent)
        return self.path

    def _link_new(self, tmp: Path, dst: Path) -> None:
        try:
            os.link(tmp, dst)
            os.unlink(tmp)
        except FileExistsError:
            raise OutputExistsError(f"{dst} was written by another process meanwhile; kept that one "
                                    "(choose another -o name, or pass --overwrite)") from None
        except OSError as exc:  # a file system without hard links
            if exc.errno not in (errno.EPERM, errno.ENOTSUP, errno.EOPNOTSUPP, errno.EXDEV, errno.EMLINK):
                raise
            if dst.exists():
                raise OutputExistsError(f"{dst} was written by another process meanwhile; kept that one") from None
            os.rename(tmp, dst)

    def abort(self, keep: bool | None = None) -> Path | None:
        """Remove the temporary file, or keep it as :attr:`keep_partial_as`; returns the kept path."""
        tmp, self.temp_path = self.temp_path, None
        if tmp is None or self.done:
            return None
        keep = self.keep_partial_as is not None if keep is None else keep
        if keep and tmp.exists():
            name = self.keep_partial_as
            if name is None:  # keep asked for without a name: it stays under its .partial name
                self.kept_path = tmp
                return tmp
            target = name
            for n in range(1, 1000):
                try:
                    os.link(tmp, target)
                except FileExistsError:
                    target = name.with_name(f"{name.stem}.{n}{name.suffix}")
                    continue
                except OSError:
                    break
                os.unlink(tmp)
                self.kept_path = target
                return target
            self.kept_path = tmp  # cannot rename: leave it under its .partial name
            return tmp
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        return None


def _fsync_dir(folder: Path) -> None:
    """Make a rename durable (best effort: not every platform opens folders)."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_output(path: str | Path, *, inputs: Iterable[str | Path] = (), overwrite: bool = False,
                  keep_partial_as: str | Path | None = None, what: OutputKind | str = "an output") -> Iterator[Path]:
    """Write ``path`` atomically: yields the temporary path to write to (module doc).

    The file appears under ``path`` only if the ``with`` body completes; an exception or
    Ctrl-C removes the temporary file (or keeps it as ``keep_partial_as``) and propagates.
    """
    out = AtomicOutput(path, inputs=inputs, overwrite=overwrite, keep_partial_as=keep_partial_as, what=what)
    tmp = out.begin()
    try:
        yield tmp
    except BaseException:
        out.abort()
        raise
    out.commit()


@contextlib.contextmanager
def atomic_outputs(paths: Sequence[str | Path], *, inputs: Iterable[str | Path] = (), overwrite: bool = False,
                   what: OutputKind | str = "an output") -> Iterator[list[Path]]:
    """Several files that appear together (a model bundle): yields their temporary paths.

    Each is checked against ``inputs`` and every other before any is written. They are
    moved into place in the order given, so the file that makes the set usable (a model's
    main JSON) goes last: a process killed between two renames leaves no set that looks
    complete. If one cannot be moved into place, those already moved are removed again
    (when they were new).
    """
    outs = [AtomicOutput(p, inputs=inputs, overwrite=overwrite, what=what) for p in paths]
    temps = []
    try:
        temps = [o.begin() for o in outs]
        yield temps
    except BaseException:
        for o in outs:
            o.abort()
        raise
    committed = []
    try:
        for o in outs:
            o.commit()
            committed.append(o)
    except BaseException:
        for o in outs:
            o.abort()
        if not overwrite:
            for o in committed:
                with contextlib.suppress(FileNotFoundError):
                    os.unlink(o.path)
        raise
