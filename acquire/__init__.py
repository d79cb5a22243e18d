"""Acquisition: sources (simulated test bed, ...) and lossless MCAP recording."""

from ..recording.blocks import AnalogBlock, AnalogChannel, CounterBlock, CounterKind, Marker, Setpoint
from .sources import Option, Source, SourceError, SourceWarning, available_sources, source_class, source_for_file

__all__ = [
    "AnalogBlock",
    "AnalogChannel",
    "CounterBlock",
    "CounterKind",
    "Marker",
    "Option",
    "Setpoint",
    "Source",
    "SourceError",
    "SourceWarning",
    "available_sources",
    "source_class",
    "source_for_file",
]
