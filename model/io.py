"""Model files as plain data: ``<stem>.json`` + ``<stem>.npz``, never pickle.

The JSON holds the format tag, architecture, scaling, chosen epoch, the trainer's
``info`` and a free provenance dict, and names the weights file; the ``.npz`` holds
exactly two float64 arrays ``W`` and ``V``, written and read with
``allow_pickle=False``.

Example
-------
>>> import tempfile
>>> import numpy as np
>>> from crankpress.model.io import save_model, load_model
>>> from crankpress.model.narx import NarxConfig, Scaling, init_model
>>> u = np.sin(np.linspace(0, 20, 200))[:, None]
>>> model = init_model(NarxConfig(n_hidden=3), Scaling.fit(u, np.cos(np.linspace(0, 20, 200))), seed=0)
>>> tmp = tempfile.TemporaryDirectory()
>>> json_path = save_model(Path(tmp.name) / "narx_1000rpm", model, provenance={"recording": "run.mcap"})
>>> json_path.name, sorted(p.name for p in json_path.parent.iterdir())
('narx_1000rpm.json', ['narx_1000rpm.json', 'narx_1000rpm.npz'])
>>> model2 = load_model(json_path)
>>> np.array_equal(model2.W, model.W) and np.array_equal(model2.V, model.V)
True
>>> tmp.cleanup()
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from crankpress.model.narx import NarxConfig, NarxModel, Scaling

__all__ = ["FORMAT", "save_model", "load_model", "ModelFileError"]

#: Format tag in every model JSON.
FORMAT = "crankpress.narx/1"


class ModelFileError(ValueError):
    """A model file is missing, malformed or of another format."""


def _paths(path) -> tuple[Path, Path]:
    p = Path(path)
    stem = p.with_suffix("") if p.suffix in (".json", ".npz") else p
    return stem.with_name(stem.name + ".json"), stem.with_name(stem.name + ".npz")


def _plain(obj):
    """JSON-able copy of ``obj`` (numpy scalars and arrays become Python types)."""
    if isinstance(obj, dict):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if obj is None or isinstance(obj, (bool, int, float, str)):
        return obj
    raise TypeError(f"cannot store {type(obj).__name__} in a model file")


def save_model(path, model: NarxModel, provenance: dict | None = None) -> Path:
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
    json_path, npz_path = _paths(path)
    json_path.parent.mkdir(parents=True, exist_ok=True)
    doc = {
        "format": FORMAT,
        "weights_file": npz_path.name,
        "config": model.config.to_dict(),
        "scaling": model.scaling.to_dict(),
        "best_epoch": _plain(model.info.get("best_epoch")),
        "info": _plain(model.info),
        "provenance": _plain(provenance or {}),
    }
    text = json.dumps(doc, indent=2, allow_nan=True)
    np.savez(npz_path, W=np.ascontiguousarray(model.W, dtype=np.float64),
             V=np.ascontiguousarray(model.V, dtype=np.float64), allow_pickle=False)
    json_path.write_text(text + "\n", encoding="utf-8")
    return json_path


def load_model(path) -> NarxModel:
    """Read a model written by :func:`save_model` (``allow_pickle=False``).

    Raises
    ------
    ModelFileError
        Missing file, wrong format tag, missing key or wrong array shapes.
    """
    json_path, _ = _paths(path)
    try:
        doc = json.loads(json_path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as exc:
        raise ModelFileError(f"cannot read model file {json_path}: {exc}") from exc
    if doc.get("format") != FORMAT:
        raise ModelFileError(f"{json_path}: format must be {FORMAT!r}, got {doc.get('format')!r}")
    npz_path = json_path.with_name(doc["weights_file"])
    try:
        with np.load(npz_path, allow_pickle=False) as z:
            if set(z.files) != {"W", "V"}:
                raise ModelFileError(f"{npz_path}: expected arrays W and V, got {z.files}")
            W, V = np.array(z["W"], dtype=np.float64), np.array(z["V"], dtype=np.float64)
        info = dict(doc.get("info") or {})
        info["provenance"] = doc.get("provenance") or {}
        return NarxModel(NarxConfig.from_dict(doc["config"]), Scaling.from_dict(doc["scaling"]),
                         W, V, info)
    except (OSError, KeyError, ValueError) as exc:
        if isinstance(exc, ModelFileError):
            raise
        raise ModelFileError(f"cannot load model {json_path}: {exc}") from exc
