"""Acquisition sources: one small base class, its declared contract, and a name registry.

A source yields typed blocks (:mod:`crankpress.recording.blocks`) in acquisition order and
describes itself through JSON-able metadata sections. Every source class declares, as
plain data, what the front door needs to offer it: its registry ``name``, the file
``suffixes`` it imports (none for a live source), a one-line ``description``, its
``options`` (:class:`Option`) and the ``metadata_sections`` it writes; it is built with
:meth:`Source.from_options`. The command line turns those declarations into arguments,
so no source module touches argparse.

Built-in sources are listed in :data:`SOURCES` and imported lazily by name, the way
python-can's interfaces are, so a missing optional driver only matters when that source
is asked for. Other packages add sources through the ``crankpress.sources`` entry-point
group (docs/importing.md); they are discovered on first use, and one that cannot be
loaded or breaks the contract is skipped with a :class:`SourceWarning` naming it.
"""

from __future__ import annotations

import functools
import importlib
import importlib.metadata
import warnings
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

from ..number_format import number

if TYPE_CHECKING:
    from ..recording.info import RecordingKind

_S = TypeVar("_S", bound="Source")

#: Built-in source name -> "module:class", in the order the command line lists them.
SOURCES = {
    "sim": "crankpress.acquire.sim.testbed:SimTestBed",
    "can": "crankpress.acquire.can_source:CanToothSource",
    "can-log": "crankpress.acquire.can_import:CanLogSource",
    "tdms": "crankpress.acquire.tdms_import:TdmsSource",
    "mdf": "crankpress.acquire.mdf_import:MdfSource",
    "csv": "crankpress.acquire.csv_import:CsvSource",
    "angle": "crankpress.acquire.angle_import:AngleSource",
    "nidaqmx": "crankpress.acquire.nidaqmx_source:NidaqmxSource",
    "sim-teeth": "crankpress.acquire.sim.teeth_source:SimTeethSource",
}

#: Entry-point group through which other distributions register sources.
ENTRY_POINT_GROUP = "crankpress.sources"


class SourceError(RuntimeError):
    """A source cannot be created or cannot deliver data; the message says what to do."""


class SourceRefused(SourceError):
    """A live source received data it cannot record as it is (a crank wheel its tooth times
    contradict, frames of other identifiers only): the source is connected and sending, and the
    message says what to state instead."""


class SourceWarning(UserWarning):
    """A source registered through an entry point was skipped (the message names it)."""


#: The type of a recording-length option (``--duration``) every source that has one declares
#: (the same converter, so that the options of several sources stay one): a number of s > 0.
DURATION_S = number(float, above=0, unit="s", name="duration")


@dataclass(frozen=True)
class Option:
    """One user-settable option of a source, as plain data.

    The command line turns it into ``--flag VALUE`` (a switch when ``type`` is ``bool``)
    whose value is passed to :meth:`Source.from_options` as the keyword :attr:`keyword`.

    Parameters
    ----------
    flag : str
        Command-line spelling, ``"--idle-timeout"``.
    type : callable
        Converter from the command-line text (``str``, ``Path``, a checked number of
        :func:`crankpress.number_format.number` such as ``number(float, above=0)`` ...; a
        ValueError it raises is the error shown for the option); ``bool`` declares an
        on/off switch whose default is ``False``.
    help : str
        One line for ``--help``; state the unit and the default in it.
    default : object
        Value when the option is not given (``None``: the source decides or requires it).
    dest : str, optional
        Keyword of :meth:`Source.from_options`; default: the flag without its dashes,
        ``-`` replaced by ``_`` (``--idle-timeout`` -> ``idle_timeout``).
    """

    flag: str
    type: Callable[[str], object]
    help: str
    default: object = None
    dest: str | None = None

    @property
    def keyword(self) -> str:
        """Keyword argument of :meth:`Source.from_options` that receives the value."""
        return self.dest or self.flag.lstrip("-").replace("-", "_")


class Source:
    """Base of every acquisition source.

    Subclasses set the class attributes below, implement :meth:`blocks` and
    :meth:`metadata`, and override :meth:`from_options` when their constructor does not
    take the options' keywords directly; the base supplies the context-manager protocol
    and an idempotent :meth:`close`.
    """

    #: Registry name (``record --source NAME``).
    name = "base"
    #: Lower-case file suffixes this source imports (``import FILE``); empty for live sources.
    suffixes: tuple[str, ...] = ()
    #: One line for ``--help`` and the docs.
    description = ""
    #: The options the source takes (:class:`Option`), keywords of :meth:`from_options`.
    options: tuple[Option, ...] = ()
    #: Top-level keys of :meth:`metadata` (docs/importing.md lists them per source).
    metadata_sections: tuple[str, ...] = ()
    #: Expected duration in seconds, for progress bars (None if unknown).
    duration_s: float | None = None
    #: What the recording's crank signal is (a :class:`~crankpress.recording.info.RecordingKind`;
    #: None: no crank signal). A source whose kind depends on its options overrides :meth:`recording_kind`.
    kind: RecordingKind | None = None
    #: Whether the edge of the tooth before the gap of its tooth wheel is unreliable (a pickup's
    #: signal sagging beside the gap), so processing leaves that tooth out of the angle map
    #: (:attr:`~crankpress.process.pipeline.PipelineConfig.skip_tooth_beside_gap`). Declared
    #: in ``metadata["source"]`` of a tooth-wheel recording.
    skip_tooth_beside_gap: bool = False

    @classmethod
    def from_options(cls, *path: Any, **options: Any) -> Source:  # (*Any, **Any): each source its own keywords
        """Create the source from its option values (file sources get the path first).

        ``options`` are keyed by :attr:`Option.keyword`; every declared option is passed
        by the command line (with its default when not given).
        """
        return cls(*path, **options)

    @classmethod
    def recording_stem(cls, **options: Any) -> str:
        """File name (without ``.mcap``) of a recording made with these options."""
        return f"{cls.name}_run"

    def metadata(self) -> dict:
        """JSON-able metadata sections, e.g. ``{"engine": {...}, "test_point": {...}}``."""
        return {}

    def recording_kind(self) -> RecordingKind | None:
        """The :class:`~crankpress.recording.info.RecordingKind` of what this source records (or None)."""
        return self.kind

    def recording_metadata(self) -> dict:
        """Every metadata section a recording of this source stores: ``source`` (its ``name``,
        declared ``kind`` and, for a tooth wheel, ``skip_tooth_beside_gap``, which
        :class:`~crankpress.recording.info.RecordingInfo` reads) and :meth:`metadata`."""
        kind = self.recording_kind()
        head: dict[str, str | bool] = {"name": self.name}
        if kind is not None:
            head["kind"] = kind.value
            if kind.chain == "teeth":
                head["skip_tooth_beside_gap"] = bool(self.skip_tooth_beside_gap)
        return {"source": head, **self.metadata()}

    def attachments(self) -> list:
        """``(name, media_type, bytes)`` tuples to store with the recording."""
        return []

    def blocks(self) -> Iterator:
        """Yield typed blocks in acquisition order."""
        raise NotImplementedError

    def close(self) -> None:
        """Release hardware; safe to call more than once."""

    def __enter__(self: _S) -> _S:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def check_source_class(cls: object, name: str | None = None) -> list[str]:
    """What is wrong with a source class's declaration (empty when it follows the contract).

    Checks the plain-data declarations only (types and spellings); what the source
    yields is checked by tests/acquire/test_sources_contract.py.
    """
    if not (isinstance(cls, type) and issubclass(cls, Source)):
        return [f"{cls!r} is not a subclass of crankpress.acquire.sources.Source"]
    problems = []
    if not isinstance(cls.name, str) or cls.name in ("", "base"):
        problems.append("it declares no name")
    elif name is not None and cls.name != name:
        problems.append(f"its name is {cls.name!r} but it is registered as {name!r}")
    d = cls.description
    if not isinstance(d, str) or not d.strip() or "\n" in d:
        problems.append("its description must be one non-empty line")
    if not isinstance(cls.suffixes, tuple) or not all(
            isinstance(s, str) and len(s) > 1 and s.startswith(".") and s == s.lower() for s in cls.suffixes):
        problems.append(f"suffixes must be a tuple of lower-case '.ext' strings, got {cls.suffixes!r}")
    if not isinstance(cls.metadata_sections, tuple) or not all(isinstance(s, str) for s in cls.metadata_sections):
        problems.append("metadata_sections must be a tuple of strings")
    if not isinstance(cls.options, tuple) or not all(isinstance(o, Option) for o in cls.options):
        return problems + ["options must be a tuple of crankpress.acquire.sources.Option"]
    for o in cls.options:
        if not (isinstance(o.flag, str) and o.flag.startswith("--") and len(o.flag) > 2):
            problems.append(f"option flag {o.flag!r} must start with --")
        if o.type is bool and o.default is not False:
            problems.append(f"switch {o.flag} must default to False")
    for attr in ("flag", "keyword"):
        values = [getattr(o, attr) for o in cls.options]
        if len(set(values)) != len(values):
            problems.append(f"option {attr}s repeat: {values}")
    return problems


def _conflicts(cls: type[Source], claimed_suffixes: dict[str, str],
               claimed_options: dict[str, tuple[str, Option]]) -> list[str]:
    """Suffixes and options of ``cls`` that clash with sources registered before it.

    Two sources may share an option (the CAN layout options, ``--duration``) when it
    has the same keyword, converter and default; the command line then offers it once.
    """
    out = [f"suffix {s} is imported by source {claimed_suffixes[s]!r} already"
           for s in cls.suffixes if s in claimed_suffixes]
    for o in cls.options:
        owner, other = claimed_options.get(o.flag, (None, None))
        if other is not None and (other.keyword, other.type, other.default) != (o.keyword, o.type, o.default):
            out.append(f"option {o.flag} differs from the one source {owner!r} declares")
    return out


@functools.cache
def _plugins() -> dict[str, importlib.metadata.EntryPoint]:
    """Entry points of the ``crankpress.sources`` group by name (not loaded yet)."""
    found: dict[str, importlib.metadata.EntryPoint] = {}
    for ep in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP):
        if ep.name in SOURCES:
            _warn(ep, f"the name {ep.name!r} is a built-in source")
        elif ep.name in found:
            _warn(ep, f"the name {ep.name!r} is registered by {found[ep.name].value!r} already")
        else:
            found[ep.name] = ep
    return found


def _warn(ep: importlib.metadata.EntryPoint, why: str) -> None:
    warnings.warn(f"{ENTRY_POINT_GROUP} entry point {ep.name!r} ({ep.value}) skipped: {why}",
                  SourceWarning, stacklevel=2)


def _load(name: str) -> type[Source]:
    """Import the class registered as ``name`` and check its declaration (SourceError if not usable)."""
    if name in SOURCES:
        module_name, _, class_name = SOURCES[name].partition(":")
        try:
            cls = getattr(importlib.import_module(module_name), class_name)
        except ImportError as exc:
            raise SourceError(
                f"source {name!r} needs a package that is not installed ({exc.name}); "
                f"install the matching extra, e.g. pip install 'crankpress[{name}]'"
            ) from exc
    else:
        ep = _plugins()[name]
        try:
            cls = ep.load()
        except Exception as exc:  # a plugin may fail in any way; it must not take the CLI down
            raise SourceError(f"{ENTRY_POINT_GROUP} entry point {name!r} ({ep.value}) cannot be "
                              f"loaded: {type(exc).__name__}: {exc}") from exc
    problems = check_source_class(cls, name)
    if problems:
        raise SourceError(f"source {name!r} ({cls!r}) breaks the source contract: " + "; ".join(problems))
    assert isinstance(cls, type) and issubclass(cls, Source)  # check_source_class said so
    return cls


def source_class(name: str) -> type[Source]:
    """Look up a source class by registry name, importing its module on demand."""
    if name in SOURCES or name in _plugins():
        return _load(name)
    known = ", ".join(available_sources())
    raise SourceError(f"unknown source {name!r}; choose one of: {known}")


@functools.cache
def available_sources() -> dict[str, type[Source]]:
    """Every usable source, name -> class: the built-ins, then the entry points by name.

    A built-in whose optional module cannot be imported is left out silently (asking for
    it by name explains what to install); an entry point that cannot be loaded, breaks
    the contract or clashes with an earlier source (suffix, option) is left out with a
    :class:`SourceWarning` naming it.
    """
    out: dict[str, type[Source]] = {}
    suffixes: dict[str, str] = {}
    options: dict[str, tuple[str, Option]] = {}
    for name in [*SOURCES, *sorted(_plugins())]:
        try:
            cls = _load(name)
        except SourceError as exc:
            if name not in SOURCES:
                _warn(_plugins()[name], str(exc))
            continue
        clashes = _conflicts(cls, suffixes, options)
        if clashes:
            _warn(_plugins()[name], "; ".join(clashes))
            continue
        out[name] = cls
        suffixes.update(dict.fromkeys(cls.suffixes, name))
        for o in cls.options:
            options.setdefault(o.flag, (name, o))
    return out


def refresh_sources() -> None:
    """Forget the discovered sources (after installing a plugin into a running process)."""
    _plugins.cache_clear()
    available_sources.cache_clear()


def source_for_file(path: str | Path) -> type[Source]:
    """The source class that imports ``path``, chosen by its suffix (case-insensitive)."""
    suffix = Path(path).suffix.lower()
    by_suffix = {s: cls for cls in available_sources().values() for s in cls.suffixes}
    if suffix in by_suffix:
        return by_suffix[suffix]
    known = ", ".join(f"{s} ({cls.name})" for s, cls in sorted(by_suffix.items()))
    raise SourceError(f"{path}: no source imports {suffix or 'files without a suffix'!r}; "
                      f"give a file of one of the known suffixes: {known}")
