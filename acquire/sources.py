"""Acquisition sources: one small base class and a name registry.

A source yields typed blocks (:mod:`crankpress.recording.blocks`) in acquisition order and
describes itself through JSON-able metadata sections. Concrete sources live in their own
modules and are imported lazily by name, the way python-can's interfaces are, so a
missing optional driver only matters when that source is asked for.
"""

from __future__ import annotations

import importlib
from collections.abc import Iterator

#: Source name -> "module:class". Extended as adapters are added.
SOURCES = {
    "sim": "crankpress.acquire.sim.testbed:SimTestBed",
    "can": "crankpress.acquire.can_source:CanToothSource",
    "can-log": "crankpress.acquire.can_import:CanLogSource",
    "tdms": "crankpress.acquire.tdms_import:TdmsSource",
    "csv": "crankpress.acquire.csv_import:CsvSource",
    "nidaqmx": "crankpress.acquire.nidaqmx_source:NidaqmxSource",
}


class SourceError(RuntimeError):
    """A source cannot be created or cannot deliver data; the message says what to do."""


class Source:
    """Base of every acquisition source.

    Subclasses implement :meth:`blocks` and :meth:`metadata`; the base supplies the
    context-manager protocol and an idempotent :meth:`close`.
    """

    #: Registry name (``--source NAME``).
    name = "base"
    #: Expected duration in seconds, for progress bars (None if unknown).
    duration_s: float | None = None

    def metadata(self) -> dict:
        """JSON-able metadata sections, e.g. ``{"engine": {...}, "test_point": {...}}``."""
        return {}

    def attachments(self) -> list:
        """``(name, media_type, bytes)`` tuples to store with the recording."""
        return []

    def blocks(self) -> Iterator:
        """Yield typed blocks in acquisition order."""
        raise NotImplementedError

    def close(self) -> None:
        """Release hardware; safe to call more than once."""

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def source_class(name: str):
    """Look up a source class by registry name, importing its module on demand."""
    try:
        target = SOURCES[name]
    except KeyError:
        known = ", ".join(sorted(SOURCES))
        raise SourceError(f"unknown source {name!r}; choose one of: {known}") from None
    module_name, _, class_name = target.partition(":")
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise SourceError(
            f"source {name!r} needs a package that is not installed ({exc.name}); "
            f"install the matching extra, e.g. pip install 'crankpress[{name}]'"
        ) from exc
    return getattr(module, class_name)
