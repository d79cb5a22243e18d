"""Import sampled signals from CSV (a time column plus signal columns) via a mapping.

``crankpress import SCOPE.csv --map MAP.toml -o OUT.mcap``: each ``[sampled.<name>]``
table of the mapping names a ``column``; the sample rate comes from the ``[csv]``
table's ``time_column`` (s; must be uniform within 1 %) or ``sample_rate_hz``. Edges are
extracted as for TDMS (:mod:`crankpress.acquire.sampled_edges`).
"""

from __future__ import annotations

import warnings
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from .import_map import ImportMap, MappedFileSource, build_blocks, load_map
from .sources import SourceError

__all__ = ["CsvSource"]


class CsvSource(MappedFileSource):
    """A CSV file of sampled signals as a source."""

    name = "csv"
    suffixes = (".csv",)
    description = "CSV of sampled pulse or tooth signals, columns mapped by --map"
    metadata_sections = ("csv",)

    def __init__(self, path, mapping, *, block_s: float = 0.1):
        self.path = Path(path)
        if not self.path.exists():
            raise SourceError(f"{self.path}: no such file")
        self.map = mapping if isinstance(mapping, ImportMap) else load_map(mapping)
        self.block_s = block_s
        delim = self.map.csv.get("delimiter", ",")
        if self.path.stat().st_size == 0:
            raise SourceError(f"{self.path}: the CSV file is empty")
        try:
            with warnings.catch_warnings():  # numpy warns of a file without rows; reported below
                warnings.simplefilter("ignore", UserWarning)
                self._data = np.genfromtxt(self.path, delimiter=delim, names=True, dtype=np.float64)
        except (ValueError, IndexError) as exc:  # IndexError: numpy on a file of blank lines
            raise SourceError(f"{self.path}: cannot be read as CSV: {exc}") from exc
        if self._data.size == 0 or self._data.dtype.names is None:
            raise SourceError(f"{self.path}: the CSV file holds no data rows")
        self._data = np.atleast_1d(self._data)
        fs = self.map.csv.get("sample_rate_hz")
        tcol = self.map.csv.get("time_column")
        if fs is None and tcol is not None:
            t = self._column("csv.time_column", tcol)
            dt = np.diff(t)
            if dt.size == 0 or dt.min() <= 0 or (dt.max() - dt.min()) > 0.01 * dt.mean():
                raise SourceError(f"{self.path}: time column {tcol!r} is not uniformly increasing")
            fs = 1.0 / float(np.mean(dt))
        self._fs = fs

    def _column(self, where, name):
        names = self._data.dtype.names
        if name not in names:
            raise SourceError(f"{self.path}: mapped column {name!r} ({where}) is not in the file; "
                              f"columns: {', '.join(names)}")
        return np.asarray(self._data[name], dtype=np.float64)

    def _read(self, where, table):
        if "column" not in table:
            raise SourceError(f"mapping: [{where}] needs column for a CSV file")
        return self._column(where, table["column"]), {}, self._fs

    def metadata(self) -> dict:
        return {"csv": {"file": self.path.name, "mapping": self.map.text}}

    def blocks(self) -> Iterator:
        if self.map.counters or self.map.analog_channels:
            raise SourceError("a CSV import maps only [sampled.*] signals")
        yield from build_blocks(self.map, self._read, block_s=self.block_s, origin=str(self.path))
