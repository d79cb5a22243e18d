"""crankpress: acquisition, processing and NARX pressure reconstruction for engine test beds.

Stages: :mod:`crankpress.acquire` (sources, MCAP recording), :mod:`crankpress.process`,
:mod:`crankpress.model`, :mod:`crankpress.viz`. Conventions live in
:mod:`crankpress.conventions`.
"""

__version__ = "0.1.0"

#: Version of the recording format written by this release (see docs/recording-format.md).
FORMAT_VERSION = 2

__all__ = ["__version__", "FORMAT_VERSION"]
