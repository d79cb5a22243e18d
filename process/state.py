"""Carrying stage state: :func:`evolve`, a fast ``dataclasses.replace`` for frozen states.

Every stage returns a *new* state instead of mutating the one it was given. With
``dataclasses.replace`` that costs ~20 us per call (it re-runs ``__init__``), which at
thousands of calls per second of data dominates the processing time; :func:`evolve`
copies the instance dict instead (~1 us). It is only for plain frozen dataclasses
without ``__post_init__`` checks or ``__slots__``.
"""

from __future__ import annotations

from typing import Any, TypeVar

T = TypeVar("T")


def evolve(obj: T, **changes: Any) -> T:
    """Copy of the frozen dataclass instance ``obj`` with ``changes`` applied."""
    new = object.__new__(type(obj))
    d = new.__dict__
    d.update(obj.__dict__)
    for name in changes:
        if name not in d:
            raise TypeError(f"{type(obj).__name__} has no field {name!r}")
    d.update(changes)
    return new
