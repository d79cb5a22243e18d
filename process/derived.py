"""Derived recordings: the one writer of a processed MCAP file and its provenance.

Every derived recording (``crankpress process`` on either path, ``crankpress record
--process`` live) is opened by :func:`open_derived`: it carries the source's engine,
sensor and test-point metadata, a ``provenance`` section (source file name and, for a
finished file, its SHA-256; the calibration's source; the settings; the crankpress
version) and the calibration table as an attachment (``encoder.json`` / ``teeth.json``).
:func:`write_derived` writes a whole file atomically (:mod:`crankpress.recording.output`), the
serialising and compressing in a writer thread unless told otherwise.
"""

from __future__ import annotations

import hashlib
import itertools
import threading
from collections.abc import Callable, Iterable
from pathlib import Path

from .. import __version__
from ..background import Behind
from ..recording.blocks import Block
from ..recording.info import WARNINGS_SECTION
from ..recording.recorder import Recorder
from .calibration import UNCALIBRATED_PREFIX, nominal_marks_source
from .pipeline import PipelineConfig

#: The frame of the tooth path's angles when the reference tooth's angle from TDC is unknown.
WHEEL_FRAME = "wheel (0 = first tooth after the gap)"
#: The frame of every angle once the firing TDC is known.
CONVENTION_FRAME = "convention (0 = firing TDC of cylinder 1)"
#: The tooth path's frame with a known TDC offset but no pressure or cam to tell the firing TDC.
TDC_FRAME = "TDC of cylinder 1, firing or gas-exchange (no pressure or cam to tell)"
#: Source metadata sections a derived recording keeps, by :attr:`PipelineConfig.kind`.
KEPT_METADATA = {"encoder": ("source", "engine", "sensors", "test_point", "simulator", "seed"),
                 "teeth": ("source", "engine", "sensors", "test_point"),
                 "angle": ("source", "engine", "sensors", "test_point", "angle_domain")}
_CALIBRATION_KEY = {"encoder": "encoder_calibration", "teeth": "tooth_calibration", "angle": "angle_axis"}
_NO_CALIBRATION = {"encoder": nominal_marks_source(),
                   "teeth": f"{UNCALIBRATED_PREFIX} (nominal pitch)",
                   "angle": "the export's crank-angle column (no crank signal)"}
_ATTACHMENT = {"encoder": "encoder.json", "teeth": "teeth.json", "angle": ""}
#: Derived blocks handed to the writer thread of :func:`write_derived` at a time (one wake-up of it).
WRITE_BATCH_BLOCKS = 32
#: Batches waiting for the writer thread, at most (a burst of a run's cycles fits without waiting).
WRITE_BEHIND_BATCHES = 16


def sha256_of(path: str | Path, chunk: int = 1 << 20, stop: threading.Event | None = None) -> str:
    """SHA-256 of a file (hex), read in ``chunk``-byte pieces (until ``stop`` is set, if given: then of
    the part read)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while not (stop is not None and stop.is_set()) and (data := f.read(chunk)):
            h.update(data)
    return h.hexdigest()


class Sha256Beside:
    """:func:`sha256_of` ``path`` in a thread from construction on (reading and hashing a file release
    the GIL): :meth:`result` waits for the digest (raising the thread's error), :meth:`cancel` stops it."""

    def __init__(self, path: str | Path) -> None:
        self._stop = threading.Event()
        self._result: list = []

        def work() -> None:
            try:
                self._result.append(sha256_of(path, stop=self._stop))
            except BaseException as exc:  # raised by result()
                self._result.append(exc)

        self._thread = threading.Thread(target=work, name="crankpress-sha256", daemon=True)
        self._thread.start()

    def result(self) -> str:
        self._thread.join()
        if isinstance(self._result[0], BaseException):
            raise self._result[0]
        return self._result[0]

    def cancel(self) -> None:
        self._stop.set()
        self._thread.join()


def frame_of(config: PipelineConfig) -> str:
    """The frame of a derived recording's angles (provenance ``frame``)."""
    if config.kind in ("encoder", "angle"):
        return CONVENTION_FRAME
    if config.tdc_offset_deg is None:
        return WHEEL_FRAME
    return CONVENTION_FRAME if config.with_pressure or config.cam is not None else TDC_FRAME


def pressure_provenance(config: PipelineConfig) -> dict:
    """``indicated_cylinders`` (1-based, the columns of ``/derived/pressure``) and ``pegging``
    (the method and its settings) of the encoder path, for a derived file's provenance."""
    cyc = config.cycles_config()
    method = cyc.pegging_method
    peg: dict = {"method": method}
    if method == "manifold":
        peg.update(channel="p_man", half_width_deg=cyc.peg_half_width_deg)
    elif method == "fixed":
        peg.update(intake_bdc_bar=cyc.intake_bdc_bar, half_width_deg=cyc.peg_half_width_deg)
    elif method == "polytropic":
        peg.update(polytropic_n=cyc.polytropic_n if cyc.polytropic_n is not None else "fitted",
                   window_deg=list(cyc.polytropic_window_deg))
    elif method == "two_point":
        peg.update(polytropic_n=cyc.polytropic_n, points_deg=list(cyc.polytropic_window_deg),
                   half_width_deg=cyc.peg_half_width_deg)
    elif method == "exhaust":
        peg.update({"channel": "p_exh"} if cyc.exhaust_from_channel else {"exhaust_bar": cyc.exhaust_bar},
                   window_deg=list(cyc.exhaust_window_deg))
    else:
        peg["detail"] = "manifold if p_man is recorded, else polytropic (decided by the data)"
    return {"indicated_cylinders": list(cyc.indicated), "pegging": peg}


def derived_metadata(config: PipelineConfig, *, source_metadata: dict, source_name: str,
                     source_sha256: str | None = None, provenance: dict | None = None) -> tuple[dict, list]:
    """Metadata and attachments of a derived recording.

    Parameters
    ----------
    config : PipelineConfig
        The chain's configuration (its ``kind``, ``calibration``, ``step_deg``).
    source_metadata : dict
        Metadata of the raw recording (or of the source being recorded).
    source_name : str
        File name of the raw recording.
    source_sha256 : str, optional
        SHA-256 of the finished raw file; None = live processing beside a recording that
        is still being written (provenance ``live: True``, no digest or settings).
    provenance : dict, optional
        More provenance notes, e.g. ``{"engine": "--engine bed3.toml (overrides the
        recording's metadata)"}`` (where the engine description used came from).

    Returns
    -------
    metadata : dict
    attachments : list of (name, media type, bytes)
    """
    kind, cal = config.kind, config.calibration
    metadata = {k: v for k, v in source_metadata.items() if k in KEPT_METADATA[kind]}
    prov: dict = {"source_recording": source_name}
    if source_sha256 is None:
        prov["live"] = True
    else:
        prov["source_sha256"] = source_sha256
    prov[_CALIBRATION_KEY[kind]] = cal.source if cal is not None else _NO_CALIBRATION[kind]
    if kind == "teeth":
        prov.update(frame=frame_of(config), tdc_offset_deg=config.tdc_offset_deg)
    if config.with_pressure:
        prov.update(pressure_provenance(config))
    if source_sha256 is not None:
        prov["step_deg"] = config.step_deg
        prov["crankpress"] = __version__
    prov.update(provenance or {})
    metadata["provenance"] = prov
    attachments = [(_ATTACHMENT[kind], "application/json", cal.to_json().encode())] if cal is not None else []
    return metadata, attachments


def open_derived(path: str | Path, config: PipelineConfig, *, source_metadata: dict, source_name: str,
                 source_sha256: str | None = None, overwrite: bool = False, inputs: Iterable[str | Path] = (),
                 keep_partial_as: str | Path | None = None, provenance: dict | None = None) -> Recorder:
    """Open a derived recording at ``path``, its metadata from :func:`derived_metadata`.

    Write the derived blocks with the recorder's ``write`` (e.g. as a
    :class:`~crankpress.process.pipeline.LivePipeline` sink) and close it at the end
    (:meth:`~crankpress.recording.recorder.Recorder.abort` it on failure). ``inputs`` and
    ``keep_partial_as`` are the recorder's.
    """
    metadata, attachments = derived_metadata(config, source_metadata=source_metadata, source_name=source_name,
                                             source_sha256=source_sha256, provenance=provenance)
    return Recorder(path, metadata, attachments, overwrite=overwrite, inputs=inputs, keep_partial_as=keep_partial_as)


def write_derived(dst: str | Path, blocks: Iterable[Block], config: PipelineConfig, *, source: str | Path,
                  source_metadata: dict, overwrite: bool = False, provenance: dict | None = None,
                  source_sha256: str | None = None, overlap: bool = True,
                  warnings: Callable[[], list[str]] | None = None) -> None:
    """Write ``blocks`` to a new derived recording ``dst`` of the raw file ``source`` (its SHA-256
    ``source_sha256``, when the caller has it already; else hashed in a thread, :class:`Sha256Beside`,
    while the chain makes its first block: the file is opened once that is made).

    ``warnings`` is called once every block is written, before the file is finished: the warnings of
    the whole run (known only then), stored in the section
    :data:`~crankpress.recording.info.WARNINGS_SECTION` after the data (``[]``: none).

    With ``overlap``, the blocks are serialised, chunked and compressed in a writer thread, in
    batches of :data:`WRITE_BATCH_BLOCKS`, at most :data:`WRITE_BEHIND_BATCHES` batches behind the
    iteration of ``blocks`` (which runs the chain in the calling thread); the same calls in the same
    order as without, so the same bytes.

    The file appears only when complete: it is written to an exclusive temporary file
    and renamed (:mod:`crankpress.recording.output`); an error (or Ctrl-C) while
    ``blocks`` are produced removes the temporary file.

    Raises
    ------
    FileExistsError
        ``dst`` exists and not ``overwrite`` (crankpress never overwrites a recording).
    ValueError
        ``dst`` is ``source`` (refused even with ``overwrite``).
    """
    source_path, dst_path = Path(source), Path(dst)
    hashing = Sha256Beside(source_path) if source_sha256 is None else None
    blocks = iter(blocks)
    try:
        first = next(blocks, None)  # (the reading and the chain start here)
        sha256 = source_sha256 if hashing is None else hashing.result()
    except BaseException:
        if hashing is not None:
            hashing.cancel()
        raise
    with open_derived(dst_path, config, source_metadata=source_metadata, source_name=source_path.name,
                      source_sha256=sha256, overwrite=overwrite, inputs=(source_path,),
                      provenance=provenance) as out:
        blocks = blocks if first is None else itertools.chain((first,), blocks)
        if not overlap:
            for d in blocks:
                out.write(d)
            found = None if warnings is None else warnings()
        else:
            found = _write_behind(out, blocks, warnings)
        if found is not None:
            out.add_final_metadata(WARNINGS_SECTION, [str(w) for w in found])


def _write_behind(out: Recorder, blocks: Iterable[Block],
                  warnings: Callable[[], list[str]] | None = None) -> list[str] | None:
    """Write ``blocks`` to ``out`` in a writer thread (:func:`write_derived` with ``overlap``); the
    result of ``warnings``, called once the last block is handed on, while the writer still writes."""

    def write(batch: list[Block]) -> None:  # in the writer thread
        for d in batch:
            out.write(d)

    with Behind(write, WRITE_BEHIND_BATCHES, name="crankpress-writer") as writer:
        batch: list[Block] = []
        for d in blocks:
            batch.append(d)
            if len(batch) == WRITE_BATCH_BLOCKS:
                writer.put(batch)
                batch = []
        if batch:
            writer.put(batch)
        return None if warnings is None else warnings()
