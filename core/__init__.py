"""crankpress: acquisition, processing and NARX pressure reconstruction for engine test beds.

Stages: :mod:`crankpress.acquire` (sources, MCAP recording), :mod:`crankpress.process`,
:mod:`crankpress.model`, :mod:`crankpress.viz`. Conventions live in
:mod:`crankpress.conventions`.
"""

from importlib.metadata import PackageNotFoundError
from importlib.metadata import version as _installed_version

try:
    #: The release, from the installed package's metadata (one source: pyproject.toml).
    __version__ = _installed_version("crankpress")
except PackageNotFoundError:  # a source tree that was never installed
    __version__ = "0+unknown"

#: Version of the recording format written by this release (see docs/recording-format.md).
FORMAT_VERSION = 3

__all__ = ["__version__", "FORMAT_VERSION"]
