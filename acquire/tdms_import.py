"""Import LabVIEW / NI TDMS recordings through a mapping file (npTDMS, optional extra).

``crankpress import RUN.tdms --map MAP.toml -o RUN.mcap``. The mapping
(:mod:`crankpress.acquire.import_map`, docs/importing.md) says which TDMS group/channel
holds which role: counter ticks of the 1 ppr and 360 ppr trains, raw int16 ADC codes
of the cylinder-pressure, manifold-pressure and cam channels, sampled pulse or tooth
signals. Scalings and sample rates come from the mapping, else from the TDMS channel
properties (``volts_per_code`` ..., ``unit_string``, ``wf_increment``).
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np

from .import_map import ImportMap, MappedFileSource, build_blocks, counters_metadata, load_map
from .sources import SourceError

__all__ = ["TdmsSource"]


def _jsonable(value):
    if isinstance(value, (bool, int, float, str)) or value is None:
        return value
    if isinstance(value, np.generic):
        return value.item() if not isinstance(value, np.datetime64) else str(value)
    return str(value)


class TdmsSource(MappedFileSource):
    """A TDMS file as a source of raw blocks.

    Parameters
    ----------
    path : str or Path
        The ``.tdms`` file.
    mapping : str, Path or ImportMap
        The mapping file (or an already loaded one).
    block_s : float
        Data per block, s.
    """

    name = "tdms"
    suffixes = (".tdms",)
    description = "LabVIEW / NI TDMS file, channels mapped to roles by --map (needs the tdms extra)"
    metadata_sections = ("tdms", "sensors")

    def __init__(self, path, mapping, *, block_s: float = 0.1):
        try:
            import nptdms
        except ImportError as exc:
            raise SourceError("TDMS import needs npTDMS: pip install 'crankpress[tdms]'") from exc
        self.path = Path(path)
        if not self.path.exists():
            raise SourceError(f"{self.path}: no such file")
        self.map = mapping if isinstance(mapping, ImportMap) else load_map(mapping)
        self.block_s = block_s
        try:
            self._file = nptdms.TdmsFile.read(str(self.path), raw_timestamps=True)
        except Exception as exc:
            raise SourceError(f"{self.path}: cannot be read as TDMS: {exc}") from exc
        groups = self._file.groups()
        if not groups or not any(len(ch) for g in groups for ch in g.channels()):
            raise SourceError(f"{self.path}: the TDMS file holds no data (no channel with values)")
        self.duration_s = None

    def _read(self, where, table):
        g_name, c_name = table.get("group"), table.get("channel")
        if g_name is None or c_name is None:
            raise SourceError(f"mapping: [{where}] needs group and channel for a TDMS file")
        try:
            ch = self._file[g_name][c_name]
        except KeyError:
            have = "; ".join(f"{g.name}: {', '.join(c.name for c in g.channels())}"
                             for g in self._file.groups())
            raise SourceError(f"{self.path}: mapped channel {g_name!r}/{c_name!r} ({where}) is not "
                              f"in the file; it has {have}") from None
        values = ch.read_data(scaled=False) if hasattr(ch, "read_data") else ch[:]
        values = np.asarray(values)
        if values.size == 0:
            raise SourceError(f"{self.path}: mapped channel {g_name!r}/{c_name!r} ({where}) is empty")
        props = {k: _jsonable(v) for k, v in ch.properties.items()}
        inc = props.get("wf_increment")
        fs = 1.0 / float(inc) if inc else None
        return values, props, fs

    def metadata(self) -> dict:
        props = {k: _jsonable(v) for k, v in self._file.properties.items()}
        sensors = {"counters": counters_metadata(self.map, self._read, origin=str(self.path)),
                   "adc": {r: dict(t) for r, t in self.map.analog_channels.items()},
                   "sampled": {r: dict(t) for r, t in self.map.sampled.items()}}
        return {"tdms": {"file": self.path.name, "properties": props, "mapping": self.map.text},
                "sensors": sensors}

    def blocks(self) -> Iterator:
        yield from build_blocks(self.map, self._read, block_s=self.block_s, origin=str(self.path))
