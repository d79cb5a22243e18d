"""Acquisition: sources (simulated test bed, ...) and lossless MCAP recording."""

from ..recording.blocks import AnalogBlock, AnalogChannel, CounterBlock, CounterKind, Marker, Setpoint
from .sources import Source, SourceError, source_class

__all__ = [
    "AnalogBlock",
    "AnalogChannel",
    "CounterBlock",
    "CounterKind",
    "Marker",
    "Setpoint",
    "Source",
    "SourceError",
    "source_class",
]
