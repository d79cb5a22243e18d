"""crankpress: acquisition, processing and NARX pressure reconstruction for engine test beds.

Stages: :mod:`crankpress.acquire` (sources, MCAP recording), :mod:`crankpress.process`,
:mod:`crankpress.model`, :mod:`crankpress.viz`. Conventions live in
:mod:`crankpress.conventions`.
"""

#: Version of the recording format written by this release (see docs/recording-format.md).
FORMAT_VERSION = 3

__all__ = ["__version__", "FORMAT_VERSION"]


def __getattr__(name: str) -> str:
    """``__version__``: the release, from the installed package's metadata (one source:
    pyproject.toml), looked up on first use: importlib.metadata costs ~50 ms, and the
    command line must reach its signal handlers before (``crankpress.cli.main``)."""
    if name != "__version__":
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    from importlib.metadata import PackageNotFoundError, version

    try:
        value = version("crankpress")
    except PackageNotFoundError:  # a source tree that was never installed
        value = "0+unknown"
    globals()["__version__"] = value
    return value
