"""Import LabVIEW / NI TDMS recordings through a mapping file (npTDMS, optional extra).

``crankpress import RUN.tdms --map MAP.toml -o RUN.mcap``. The mapping
(:mod:`crankpress.acquire.import_map`, docs/importing.md) says which TDMS group/channel
holds which role: counter ticks of the 1 ppr and 360 ppr trains (or of a crank tooth wheel), raw int16 ADC codes
or float samples of the cylinder-pressure, manifold-pressure and cam channels, sampled
pulse or tooth signals. Scalings and sample rates come from the mapping, else from the
TDMS channel properties: the DAQmx scale chain (``NI_Scale[n]_*``, applied by npTDMS),
``volts_per_code`` ..., ``unit_string``, ``wf_increment``; ``wf_start_offset`` places a
channel's first sample on the time axis (channels in groups started apart).

DAQmx scaling of an analogue channel (unless the mapping gives a scaling of its own):
raw int16 codes under a chain of linear scales are recorded as codes with the chain folded
into ``volts_per_code``/``volts_offset`` (lossless); any other chain (polynomial, table,
...) and float channels are recorded as the scaled float64 samples.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from .import_map import (
    START_S,
    ImportMap,
    MappedFileSource,
    build_blocks,
    load_map,
    mapped_sensors_metadata,
)
from .sources import SourceError

__all__ = ["TdmsSource", "daqmx_scaling"]

_MAPPING_SCALE_KEYS = ("volts_per_code", "volts_offset")


def _raw_dtype(channel: Any) -> np.dtype:
    """dtype of a channel's stored (unscaled) values (``channel.dtype`` is the scaled one)."""
    nptype = getattr(channel.data_type, "nptype", None)
    return np.dtype(nptype) if nptype is not None else np.dtype(object)


def daqmx_scaling(channel: Any, group: Any, file: Any) -> tuple:
    """The DAQmx scale chain of a TDMS channel, as ``(kind, linear, description)``.

    ``kind`` is ``None`` (no chain, or the data were stored scaled), ``"linear"`` (every
    scale from the raw data to the last one is linear: ``linear = (slope, intercept)`` of
    their composition) or the name of the first other scale type (``linear`` is ``None``).
    """
    from nptdms import scaling as S

    chain = S.get_scaling(channel.properties, group.properties, file.properties)
    if chain is None:
        return None, None, ""
    scales: list = []
    index: Any = len(chain.scalings) - 1  # int, or None past a raw-data scaler
    while index != S.RAW_DATA_INPUT_SOURCE:
        if not 0 <= index < len(chain.scalings):
            return "invalid", None, f"NI_Scale chain refers to scale {index}, which does not exist"
        sc = chain.scalings[index]
        scales.append((index, sc))
        index = getattr(sc, "input_source", None)
        if index is None:  # a scaler from DAQmx raw data, or an add/subtract of two inputs
            break
    names = [f"NI_Scale[{i}] {type(sc).__name__.replace('Scaling', '')}" for i, sc in reversed(scales)]
    desc = "DAQmx " + " -> ".join(names)
    if all(isinstance(sc, (S.LinearScaling, S.NoOpScaling)) for _, sc in scales) and index is not None:
        slope, intercept = 1.0, 0.0
        for _, sc in reversed(scales):  # from the raw data on
            if isinstance(sc, S.LinearScaling):
                slope, intercept = slope * float(sc.slope), intercept * float(sc.slope) + float(sc.intercept)
        return "linear", (slope, intercept), f"{desc} (slope {slope:.9g}, intercept {intercept:.9g})"
    first_other = next(sc for _, sc in reversed(scales) if not isinstance(sc, (S.LinearScaling, S.NoOpScaling)))
    return type(first_other).__name__.replace("Scaling", "").lower(), None, desc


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

    def __init__(self, path: str | Path, mapping: str | Path | ImportMap, *, block_s: float = 0.1) -> None:
        try:
            import nptdms
        except ImportError as exc:
            raise SourceError("TDMS import needs npTDMS: pip install 'crankpress[tdms]'") from exc
        self.path = Path(path)
        if not self.path.exists():
            raise SourceError(f"{self.path}: no such file")
        self.map = mapping if isinstance(mapping, ImportMap) else load_map(mapping)
        if self.map.edges:
            raise SourceError(f"mapping: [edges.{next(iter(self.map.edges))}] is for edge lists in text exports; "
                              "a TDMS file maps tick channels in [counters.*] or sampled signals in [sampled.*]")
        self.block_s = block_s
        try:
            self._file = nptdms.TdmsFile.read(str(self.path), raw_timestamps=True)
        except Exception as exc:
            raise SourceError(f"{self.path}: cannot be read as TDMS: {exc}; check that the file is complete (save "
                              "it again from the acquisition software)") from exc
        groups = self._file.groups()
        if not groups or not any(len(ch) for g in groups for ch in g.channels()):
            raise SourceError(f"{self.path}: the TDMS file holds no data (no channel with values)")
        self.duration_s = None

    def _read(self, where, table):
        g_name, c_name = table.get("group"), table.get("channel")
        if g_name is None or c_name is None:
            raise SourceError(f"mapping: [{where}] needs group and channel for a TDMS file; add both")
        try:
            ch = self._file[g_name][c_name]
        except KeyError:
            have = "; ".join(f"{g.name}: {', '.join(c.name for c in g.channels())}"
                             for g in self._file.groups())
            raise SourceError(f"{self.path}: mapped channel {g_name!r}/{c_name!r} ({where}) is not "
                              f"in the file (its groups and channels: {have}); map one of those") from None
        props = {k: _jsonable(v) for k, v in ch.properties.items()}
        plan = self._plan(where, table, ch)
        scaled = plan["stored"] == "scaled float64"
        values = np.asarray(ch.read_data(scaled=scaled))
        if values.size == 0:
            raise SourceError(f"{self.path}: mapped channel {g_name!r}/{c_name!r} ({where}) is empty; map a channel "
                              "that holds samples")
        if scaled:
            values = values.astype(np.float64, copy=False)
            props.update(volts_per_code=1.0, volts_offset=0.0)
        elif plan["source"] == "linear":
            props.update(volts_per_code=plan["volts_per_code"], volts_offset=plan["volts_offset"])
        if plan["source"] in ("linear", "chain"):
            props["scaling"] = plan["scaling"]
        inc = props.get("wf_increment")
        fs = 1.0 / float(inc) if inc else None
        start = props.get("wf_start_offset", 0.0)
        try:
            props[START_S] = float(start)
        except (TypeError, ValueError):
            raise SourceError(f"{self.path}: {g_name!r}/{c_name!r} ({where}): its wf_start_offset property is "
                              f"{start!r}, not a number of seconds; correct or delete the property") from None
        return values, props, fs

    def _plan(self, where: str, table: dict, ch: Any) -> dict:
        """How an analogue channel's values are read and scaled (for ``_read`` and the metadata)."""
        if not where.startswith("analog."):
            return {"source": "none", "stored": "raw"}
        kind, linear, desc = daqmx_scaling(ch, self._file[table["group"]], self._file)
        if kind == "invalid":
            raise SourceError(f"{self.path}: {table['group']!r}/{table['channel']!r} ({where}): {desc}")
        if kind is None or any(k in table for k in _MAPPING_SCALE_KEYS):
            note = f" (ignored: the mapping gives the scaling; {desc})" if kind else ""
            return {"source": "mapping" if any(k in table for k in _MAPPING_SCALE_KEYS) else "none",
                    "stored": "raw", "scaling": note}
        raw_int16 = _raw_dtype(ch) == np.int16
        if kind == "linear" and raw_int16:
            return {"source": "linear", "stored": "int16 codes", "scaling": desc,
                    "volts_per_code": linear[0], "volts_offset": linear[1]}
        return {"source": "chain", "stored": "scaled float64", "scaling": desc}

    def _scaling_metadata(self) -> dict:
        from .import_map import scaling_source

        out = {}
        for role, t in self.map.analog_channels.items():
            try:
                ch = self._file[t["group"]][t["channel"]]
            except KeyError:
                continue  # reported by blocks()
            plan = self._plan(f"analog.channels.{role}", t, ch)
            props = {k: _jsonable(v) for k, v in ch.properties.items()}
            if plan["source"] in ("linear", "chain"):
                props["scaling"] = plan["scaling"]
            source = scaling_source(t, props) + (plan.get("scaling", "") if plan["source"] == "mapping" else "")
            stored = plan["stored"] if plan["stored"] != "raw" else (
                "int16 codes" if _raw_dtype(ch) == np.int16 else f"{_raw_dtype(ch).name} samples")
            if "quantise_step" in t:
                stored = f"int16 codes (quantised, step {t['quantise_step']})"
            out[role] = {"scaling": source, "stored": stored}
        return out

    def metadata(self) -> dict:
        props = {k: _jsonable(v) for k, v in self._file.properties.items()}
        sensors = mapped_sensors_metadata(self.map, self._read, self._scaling_metadata(), origin=str(self.path))
        return {"tdms": {"file": self.path.name, "properties": props, "mapping": self.map.text},
                "sensors": sensors}

    def blocks(self) -> Iterator:
        self._sampled_notes: list[str] = []
        yield from build_blocks(self.map, self._read, block_s=self.block_s, origin=str(self.path),
                                notes=self._sampled_notes,
                                clock=lambda: "the channels' wf_increment (s per sample) or [analog] sample_rate_hz")
