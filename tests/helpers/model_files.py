"""A lone NARX network as a model file (``crankpress.narx/1``): the tests' shorthand for
:func:`crankpress.model.io.write_document` of :func:`~crankpress.model.io.model_document`
and its reading back, the way a bundle's RAGD file is written and read."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from crankpress.model.io import _paths, _plain, model_document, model_from_document, read_document, write_document
from crankpress.model.narx import NarxModel


def save_model(path: str | Path, model: NarxModel, provenance: dict[str, Any] | None = None) -> Path:
    """Write ``<stem>.json`` and ``<stem>.npz``.

    Parameters
    ----------
    path : str or Path
        Stem (``.json``/``.npz`` suffix optional).
    model : NarxModel
    provenance : dict, optional
        Plain data (source recording, encoder calibration, git commit, ...).

    Returns
    -------
    Path
        The JSON file.
    """
    return write_document(path, {**model_document(model), "provenance": _plain(provenance or {})})


def load_model(path: str | Path) -> NarxModel:
    """Read a model written by :func:`save_model` (``allow_pickle=False``).

    Raises
    ------
    ModelFileError
        Missing file, wrong format tag, missing key or wrong array shapes.
    """
    json_path, _ = _paths(path)
    doc = read_document(json_path)
    doc.setdefault("provenance", {})
    return model_from_document(doc, str(json_path))
