"""Model files as plain data: ``<stem>.json`` + ``<stem>.npz``, never pickle.

A *document* is the plain-data form of an estimator (its ``to_dict()``): JSON types plus
float64 arrays. On disk the arrays go into ``<stem>.npz`` (written and read with
``allow_pickle=False``), which the JSON names under ``weights_file``; the rest is the JSON.

A NARX network's document (format ``crankpress.narx/1``) holds the format tag,
architecture, scaling, chosen epoch, the trainer's ``info`` and a free provenance dict;
its ``.npz`` holds exactly two float64 arrays ``W`` and ``V``.

A trained *bundle* (RAGD and its baselines) is a few such files with one stem, in the
layout :data:`BUNDLE_LAYOUT` (unchanged since the first release, so every bundle ever
written loads): ``STEM.json``/``.npz`` (RAGD), ``STEM.teacher_forced.json``/``.npz``,
``STEM.baselines.json`` (physical inverse constants, average cycle, inputs and, if the
bundle has estimators beyond those four, their documents under ``estimators``) and
``STEM.curves.json`` (per-epoch training curves).

Example
-------
>>> import tempfile
>>> import numpy as np
>>> from crankpress.model.io import model_document, model_from_document, read_document, write_document
>>> from crankpress.model.narx import NarxConfig, Scaling, init_model
>>> u = np.sin(np.linspace(0, 20, 200))[:, None]
>>> model = init_model(NarxConfig(n_hidden=3), Scaling.fit(u, np.cos(np.linspace(0, 20, 200))), seed=0)
>>> tmp = tempfile.TemporaryDirectory()
>>> doc = {**model_document(model), "provenance": {"recording": "run.mcap"}}
>>> json_path = write_document(Path(tmp.name) / "narx_1000rpm", doc)
>>> json_path.name, sorted(p.name for p in json_path.parent.iterdir())
('narx_1000rpm.json', ['narx_1000rpm.json', 'narx_1000rpm.npz'])
>>> model2 = model_from_document(read_document(json_path), str(json_path))
>>> np.array_equal(model2.W, model.W) and np.array_equal(model2.V, model.V)
True
>>> tmp.cleanup()
"""

from __future__ import annotations

import io
import json
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from crankpress.documents import loads_json
from crankpress.model.estimator import EstimatorKind, key_of, label_of
from crankpress.model.narx import NarxConfig, NarxModel, Scaling
from crankpress.plausibility import PRESSURE_LIMIT_BAR
from crankpress.recording.output import OutputKind, atomic_outputs

if TYPE_CHECKING:
    from crankpress.model.estimator import Estimator

#: A path as the functions of this module take it.
PathLike = str | Path
#: Files a model file must not overwrite (None entries are skipped).
Inputs = Sequence[PathLike | None]

__all__ = ["FORMAT", "FORMAT_PRIOR", "ModelFileError", "model_document",
           "model_from_document", "write_document", "read_document", "BUNDLE_LAYOUT", "save_bundle_files",
           "load_bundle_files", "bundle_paths"]

#: Format tag in every model JSON.
FORMAT = "crankpress.narx/1"
#: Format tag of a network on a prior (the prior's document under ``prior``): only a
#: bundle (:func:`load_bundle_files`) reads it; older releases refuse it by the tag.
FORMAT_PRIOR = "crankpress.narx/2"


class ModelFileError(ValueError):
    """A model file is missing, malformed or of another format."""


def _paths(path: PathLike) -> tuple[Path, Path]:
    p = Path(path)
    stem = p.with_suffix("") if p.suffix in (".json", ".npz") else p
    return stem.with_name(stem.name + ".json"), stem.with_name(stem.name + ".npz")


def _plain(obj: Any) -> Any:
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


# ---- documents ---------------------------------------------------------------------

def _write_files(files: dict[Path, bytes], inputs: Inputs = (), overwrite: bool = True) -> None:
    """Write ``{path: bytes}`` so that all of the files appear together, or none
    (:func:`crankpress.recording.output.atomic_outputs`; none of them may be one of ``inputs``)."""
    paths = list(files)
    given = [p for p in inputs if p is not None]  # check_output skips None
    with atomic_outputs(paths, inputs=given, overwrite=overwrite, what=OutputKind.MODEL) as temps:
        for tmp, path in zip(temps, paths, strict=True):
            tmp.write_bytes(files[path])


def _document_files(path: PathLike, doc: Mapping[str, Any]) -> tuple[Path, dict[Path, bytes]]:
    """The JSON path of :func:`write_document` and ``{path: bytes}`` of its files."""
    json_path, npz_path = _paths(path)
    arrays = {k: np.ascontiguousarray(v, dtype=np.float64) for k, v in doc.items() if isinstance(v, np.ndarray)}
    head: dict[str, Any] = {"format": doc["format"]} if "format" in doc else {}
    if arrays:
        head["weights_file"] = npz_path.name
    body = {k: _plain(v) for k, v in doc.items() if k not in arrays and k not in head}
    text = json.dumps({**head, **body}, indent=2, allow_nan=True)
    files: dict[Path, bytes] = {}
    if arrays:
        buf = io.BytesIO()
        np.savez(buf, **arrays, allow_pickle=False)
        files[npz_path] = buf.getvalue()
    files[json_path] = (text + "\n").encode("utf-8")
    return json_path, files


def write_document(path: PathLike, doc: Mapping[str, Any], *, inputs: Inputs = (), overwrite: bool = True) -> Path:
    """Write a plain-data document: its top-level arrays into ``<stem>.npz``, the rest as JSON.

    ``format`` (if present) stays the first key, followed by ``weights_file`` (the npz's
    name) when there are arrays. Both files appear together, written atomically, and
    neither may be one of ``inputs``. Returns the JSON file.
    """
    json_path, files = _document_files(path, doc)
    _write_files(files, inputs, overwrite)
    return json_path


def _own_weights(json_path: Path, name: str) -> Path:
    """The weights file ``name`` beside ``json_path``, refused when it is a link to a file outside
    the model's folder."""
    npz_path = json_path.with_name(name)
    if npz_path.is_symlink() and npz_path.resolve().parent != json_path.resolve().parent:
        raise ModelFileError(f"{json_path}: weights_file {name!r} is a link to {npz_path.resolve()}, outside the "
                             f"model's folder; copy the weights into {json_path.parent} as {name}")
    return npz_path


def read_document(path: PathLike) -> dict[str, Any]:
    """Inverse of :func:`write_document` (arrays as float64 ndarrays, ``allow_pickle=False``).

    Raises
    ------
    ModelFileError
        The JSON or its npz cannot be read.
    """
    json_path, _ = _paths(path)
    try:
        doc = loads_json(json_path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ModelFileError(f"{json_path}: cannot read model file ({exc.strerror or exc}); check the path (train "
                             "writes MODEL.json beside MODEL.npz)") from exc
    except ValueError as exc:  # JSONDecodeError, UnicodeDecodeError
        raise ModelFileError(f"{json_path}: not JSON ({exc}); give the .json a `crankpress train` wrote") from exc
    if not isinstance(doc, dict):
        raise ModelFileError(f"{json_path}: a JSON {type(doc).__name__}, not a crankpress model file (a JSON "
                             "object); give the .json a `crankpress train` wrote")
    if "weights_file" in doc:
        name = doc["weights_file"]
        if not isinstance(name, str) or not name or Path(name).name != name:
            raise ModelFileError(f"{json_path}: weights_file is {name!r}; expected the name of the .npz file "
                                 "beside it")
        npz_path = _own_weights(json_path, name)
        try:
            with np.load(npz_path, allow_pickle=False) as z:
                doc.update({k: np.array(z[k], dtype=np.float64) for k in z.files})
        except OSError as exc:
            raise ModelFileError(f"{npz_path}: cannot read the model weights ({exc.strerror or exc}); "
                                 f"copy {npz_path.name} beside {json_path.name}, or train the model again") from exc
        except Exception as exc:  # a damaged archive fails in zipfile, zlib or numpy, each its own way
            raise ModelFileError(f"{npz_path}: damaged model weights ({type(exc).__name__}: {exc}); "
                                 f"train the model again or restore {npz_path.name}") from exc
    return doc


def model_document(model: NarxModel) -> dict[str, Any]:
    """The document of a NARX network (format :data:`FORMAT`, weights as arrays)."""
    return {
        "format": FORMAT,
        "config": model.config.to_dict(),
        "scaling": model.scaling.to_dict(),
        "best_epoch": _plain(model.info.get("best_epoch")),
        "info": _plain(model.info),
        "W": np.ascontiguousarray(model.W, dtype=np.float64),
        "V": np.ascontiguousarray(model.V, dtype=np.float64),
    }


def model_from_document(doc: Mapping[str, Any], name: str = "model") -> NarxModel:
    """Inverse of :func:`model_document` (``W``, ``V`` as arrays or lists).

    A ``provenance`` entry of the document is put into the model's ``info``.

    Raises
    ------
    ModelFileError
        Wrong format tag, missing key or wrong array shapes (``name`` is in the message).
    """
    if doc.get("format") == FORMAT_PRIOR:
        raise ModelFileError(f"{name}: a network on a prior (format {FORMAT_PRIOR!r}): read it with "
                             "crankpress.model.workflow.load_bundle, which loads the prior too")
    if doc.get("format") != FORMAT:
        raise ModelFileError(f"{name}: format must be {FORMAT!r}, got {doc.get('format')!r}")
    arrays = {k for k in ("W", "V") if k in doc}
    extra = {k for k, v in doc.items() if isinstance(v, np.ndarray)} - arrays
    if arrays != {"W", "V"} or extra:
        raise ModelFileError(f"{name}: expected arrays W and V, got {sorted(arrays | extra)}")
    check_values("ragd", doc, name)
    try:
        W, V = np.array(doc["W"], dtype=np.float64), np.array(doc["V"], dtype=np.float64)
        info = dict(doc.get("info") or {})
        if "provenance" in doc:
            info["provenance"] = doc.get("provenance") or {}
        config, scaling = NarxConfig.from_dict(doc["config"]), Scaling.from_dict(doc["scaling"])
        model = NarxModel(config, scaling, W, V, info)
    except KeyError as exc:
        raise ModelFileError(f"{name}: missing entry {exc}; not a complete crankpress model file") from exc
    except (ValueError, TypeError, AttributeError, ArithmeticError) as exc:
        raise ModelFileError(f"{name}: cannot load the model ({exc})") from exc
    check_model(model, name)
    return model


def check_model(model: NarxModel, name: str = "model") -> None:
    """Refuse weights and scalings a model cannot be run with (ModelFileError naming ``name``):
    weights that are not finite or beyond :data:`MAX_WEIGHT`, an input scaling whose length is
    not the number of inputs, scales and offsets outside the bounds of :func:`check_values`."""
    for key, w in (("W", model.W), ("V", model.V)):
        _weights(f"{name}: weights {key}", w)
    s, n = model.scaling, model.config.n_inputs
    for key in ("input_offset", "input_scale"):
        v = np.asarray(getattr(s, key), dtype=np.float64)
        if v.shape != (n,):
            raise ModelFileError(f"{name}: scaling.{key} has {v.size} values, the model has {n} inputs; "
                                 f"it must hold one per input; {RETRAIN}")
    _numbers(name, "scaling.input_offset", s.input_offset, -MAX_INPUT_UNITS, MAX_INPUT_UNITS, "finite")
    _numbers(name, "scaling.input_scale", s.input_scale, 0.0, MAX_INPUT_UNITS, "finite and > 0", lo_open=True)
    _number(name, "scaling.target_scale_bar", s.target_scale_bar, 0.0, MAX_PRESSURE_BAR, "finite and > 0",
            lo_open=True)
    _number(name, "scaling.target_offset_bar", s.target_offset_bar, -MAX_PRESSURE_BAR, MAX_PRESSURE_BAR, "finite")


# ---- value checks: one schema of a model file's values -------------------------------

#: What every refusal of a model file's value tells the user to do.
RETRAIN = "retrain the model or restore the file"
#: Largest magnitude of a network weight. The network runs on scaled inputs and target
#: (zero mean, unit spread), the hidden units are logistic (saturated beyond |W x| ~ 40) and the
#: output is O(1): trained weights are O(1..100) (3.4 and 0.93 for the CLI's default training),
#: so a weight beyond 1e6 is four orders past any trained network: damage, not a model.
MAX_WEIGHT = 1.0e6
#: Largest magnitude of a pressure a model stores (bar): an offset or scale of the target,
#: the physical inverse's clipping range and p0, the average cycle. Cylinder-pressure sensors
#: end at 250-500 bar; twice the largest range leaves room for any engine.
MAX_PRESSURE_BAR = 2.0 * PRESSURE_LIMIT_BAR
#: Largest magnitude of a kinematic quantity a model stores in its input's unit (an input
#: offset or scale, an inverse model's centre and half range): crank speeds stay below
#: 20,000 rpm (2100 rad/s), accelerations below ~1e5 rad/s^2 (a gas torque of 1 kNm on a crank
#: train of 0.01 kg m^2) and jerks (rad/s^2 per rad) below ~1e8 at any speed; 1e9 is past all.
MAX_INPUT_UNITS = 1.0e9
#: Largest magnitude of an inverse model's coefficient (bar per unit of a feature that lies in
#: [-clip, clip]); fitted ones are O(1..100) bar (16 for the CLI's default training); as MAX_WEIGHT.
MAX_COEFFICIENT_BAR = 1.0e6
#: Largest magnitude of the physical inverse's fitted inertia, kg m^2: a car engine's crank
#: train with its dyno is 0.1-1 kg m^2, a large marine engine's ~1e5.
MAX_INERTIA_KG_M2 = 1.0e6
#: Largest count of a model's architecture (hidden neurons, delays, samples per cycle, a
#: Chebyshev order or an input index): a network of 1e6 neurons or a delay line of 1e6 samples
#: (1400 cycles at 1 deg) is no trained model; the shapes of its arrays are checked besides.
MAX_COUNT = 1_000_000


def _fail(where: str, key: str, value: Any, what: str) -> ModelFileError:
    text = repr(value) if not isinstance(value, (list, tuple)) or len(value) <= 8 else f"[{len(value)} values]"
    return ModelFileError(f"{where}: {key} = {text}; {what}; {RETRAIN}")


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, (bool, np.bool_))


def _number(where: str, key: str, value: Any, lo: float, hi: float, what: str = "finite", *,
            lo_open: bool = False) -> float:
    """``value`` as a float in ``[lo, hi]`` (``(lo, hi]`` with ``lo_open``), else a ModelFileError
    saying it must be ``what`` and within the bounds."""
    ok = _is_number(value) and math.isfinite(float(value)) and (float(value) > lo if lo_open else float(value) >= lo) \
        and float(value) <= hi
    if not ok:
        raise _fail(where, key, value, f"it must be {what}, within {'(' if lo_open else '['}{lo:g}, {hi:g}]")
    return float(value)


def _numbers(where: str, key: str, values: Any, lo: float, hi: float, what: str = "finite", *,
             lo_open: bool = False, size: int | None = None) -> np.ndarray:
    """A list (or array) of numbers, each as :func:`_number`; ``size``: its required length."""
    if isinstance(values, np.ndarray):
        values = values.tolist()
    if not isinstance(values, (list, tuple)) or not values or (size is not None and len(values) != size):
        need = f"{size} numbers" if size is not None else "a non-empty list of numbers"
        raise _fail(where, key, values, f"expected {need}")
    a = np.asarray([v if _is_number(v) else np.nan for v in values], dtype=np.float64)
    bad = ~np.isfinite(a) | (a <= lo if lo_open else a < lo) | (a > hi)
    if bad.any():
        raise _fail(where, key, values, f"every value must be {what}, within {'(' if lo_open else '['}{lo:g}, {hi:g}] "
                                        f"({int(bad.sum())} are not)")
    return a


def _integer(where: str, key: str, value: Any, lo: int, hi: int = MAX_COUNT, *, optional: bool = False) -> int | None:
    """An integer in ``[lo, hi]`` (a JSON integer: not 6.5, not "2", not true), or None when ``optional``."""
    if value is None and optional:
        return None
    if not isinstance(value, (int, np.integer)) or isinstance(value, (bool, np.bool_)) or not lo <= value <= hi:
        raise _fail(where, key, value, f"it must be an integer from {lo} to {hi}"
                                       + (" (or null)" if optional else ""))
    return int(value)


def _table(where: str, key: str, value: Any) -> dict:
    if not isinstance(value, dict):
        raise ModelFileError(f"{where}: cannot load the model ({key} is a JSON {type(value).__name__}, expected an "
                             f"object); {RETRAIN}")
    return value


def _array(where: str, key: str, value: Any, shape: tuple[int | None, ...]) -> np.ndarray:
    """A float array of ``shape`` (None: any length) from an ndarray or nested lists."""
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ModelFileError(f"{where}: {key} is not an array of numbers; {RETRAIN}") from None
    if a.ndim != len(shape) or any(n is not None and n != m for n, m in zip(shape, a.shape, strict=True)) \
            or a.size == 0:
        want = "(" + ", ".join("n" if n is None else str(n) for n in shape) + ("," if len(shape) == 1 else "") + ")"
        raise ModelFileError(f"{where}: {key} has shape {a.shape}, expected {want} and not empty; {RETRAIN}")
    return a


def _weights(what: str, w: np.ndarray, bound: float = MAX_WEIGHT) -> None:
    """Refuse non-finite values and values beyond ``bound`` (``what`` names the file and array)."""
    w = np.asarray(w, dtype=np.float64)
    if not np.all(np.isfinite(w)):
        raise ModelFileError(f"{what} hold {int(np.sum(~np.isfinite(w)))} non-finite values (NaN/inf); {RETRAIN}")
    big = np.abs(w) > bound
    if big.any():
        raise ModelFileError(f"{what} hold {int(big.sum())} values beyond +-{bound:g} (largest "
                             f"{float(np.abs(w).max()):.3g}); a fitted model's are O(1..100): {RETRAIN}")


def _check_network(doc: Mapping[str, Any], where: str) -> None:
    """A NARX network's document: integer architecture, input names, scaling, W and V."""
    config = _table(where, "config", doc["config"])
    n = _integer(where, "config.n_inputs", config["n_inputs"], 1, 64)
    d = _integer(where, "config.input_delay", config["input_delay"], 0)
    lag = _integer(where, "config.output_delay", config["output_delay"], 1)
    m = _integer(where, "config.n_hidden", config["n_hidden"], 1)
    assert n is not None and d is not None and lag is not None and m is not None  # not optional
    names = config["input_names"]
    if not isinstance(names, list) or len(names) != n or not all(isinstance(v, str) and v for v in names):
        raise _fail(where, "config.input_names", names, f"expected {n} input names (config.n_inputs), such as "
                                                        "\"alpha_rad_s2\"")
    scaling = _table(where, "scaling", doc["scaling"])
    for key in ("input_offset", "input_scale"):
        v = scaling[key]
        if isinstance(v, list) and len(v) != n:  # the length first: the message a user can act on
            raise ModelFileError(f"{where}: scaling.{key} has {len(v)} values, the model has {n} inputs; "
                                 f"it must hold one per input; {RETRAIN}")
    _numbers(where, "scaling.input_offset", scaling["input_offset"], -MAX_INPUT_UNITS, MAX_INPUT_UNITS, size=n)
    _numbers(where, "scaling.input_scale", scaling["input_scale"], 0.0, MAX_INPUT_UNITS, "finite and > 0",
             lo_open=True, size=n)
    _number(where, "scaling.target_offset_bar", scaling["target_offset_bar"], -MAX_PRESSURE_BAR, MAX_PRESSURE_BAR)
    _number(where, "scaling.target_scale_bar", scaling["target_scale_bar"], 0.0, MAX_PRESSURE_BAR, "finite and > 0",
            lo_open=True)
    n_reg = 1 + n * (d + 1) + lag
    for key, shape in (("W", (m, n_reg)), ("V", (m + 1,))):
        if key in doc:
            try:
                w = np.asarray(doc[key], dtype=np.float64) if isinstance(doc[key], (list, np.ndarray)) else None
            except (TypeError, ValueError):
                w = None
            if w is None or w.shape != shape:
                got = None if w is None else w.shape
                raise ModelFileError(f"{where}: {key} must have shape {shape} (n_hidden {m}, {n} inputs, delays "
                                     f"{d}/{lag}), got {got}; {RETRAIN}")
            _weights(f"{where}: weights {key}", w)
    if doc.get("best_epoch") is not None:
        _integer(where, "best_epoch", doc["best_epoch"], 0)
    if doc.get("format") == FORMAT_PRIOR:
        prior = doc.get("prior")
        if isinstance(prior, dict) and prior.get("kind") in _CHECKS and prior["kind"] not in ("ragd", "teacher_forced"):
            check_values(prior["kind"], {k: v for k, v in prior.items() if k != "kind"}, f"{where} prior")


def _check_average_cycle(doc: Mapping[str, Any], where: str) -> None:
    a = _array(where, "mean_cycle_bar", doc["mean_cycle_bar"], (None,))
    _numbers(where, "mean_cycle_bar", a, -MAX_PRESSURE_BAR, MAX_PRESSURE_BAR, "a pressure in bar")


def _check_physical_inverse(doc: Mapping[str, Any], where: str) -> None:
    _integer(where, "input_index", doc["input_index"], 0, 63)
    _number(where, "theta0_deg", doc["theta0_deg"], -720.0, 720.0)
    _number(where, "step_deg", doc["step_deg"], 0.0, 720.0, "finite and > 0", lo_open=True)
    _numbers(where, "eps_fractions", doc["eps_fractions"], 0.0, 10.0, "finite and > 0", lo_open=True)
    _number(where, "eps_fraction", doc["eps_fraction"], 0.0, 10.0, "finite and > 0 (a fraction of the largest lever)",
            lo_open=True)
    _number(where, "inertia_kg_m2", doc["inertia_kg_m2"], -MAX_INERTIA_KG_M2, MAX_INERTIA_KG_M2)
    p = {k: _number(where, k, doc[k], -MAX_PRESSURE_BAR, MAX_PRESSURE_BAR, "a pressure in bar")
         for k in ("p0_bar", "p_lo_bar", "p_hi_bar")}
    if p["p_lo_bar"] > p["p_hi_bar"]:
        raise _fail(where, "p_lo_bar", p["p_lo_bar"], f"it must not exceed p_hi_bar = {p['p_hi_bar']:g}")
    geo = doc.get("geometry")
    if geo is not None:
        from crankpress.engine_description import EngineDescription, EngineFileError

        try:
            EngineDescription.from_metadata(_table(where, "geometry", geo), origin=where)
        except EngineFileError as exc:
            raise ModelFileError(f"{exc}; {RETRAIN}") from None


def _check_inverse_model(doc: Mapping[str, Any], where: str) -> None:
    idx = {k: _integer(where, k, doc[k], 0, 63, optional=True) for k in ("omega_index", "alpha_index")}
    if idx["omega_index"] is None and idx["alpha_index"] is None:
        raise _fail(where, "alpha_index", None, "an inverse model needs omega_index or alpha_index")
    _number(where, "step_deg", doc["step_deg"], 0.0, 720.0, "finite and > 0", lo_open=True)
    orders = doc["orders"]
    if not isinstance(orders, list) or not orders:
        raise _fail(where, "orders", orders, "expected a non-empty list of Chebyshev orders")
    for i, k in enumerate(orders):
        _integer(where, f"orders[{i}]", k, 1, 20)
    _numbers(where, "window_degs", doc["window_degs"], 0.0, 720.0, "finite and > 0", lo_open=True)
    _numbers(where, "ridges", doc["ridges"], 0.0, 1.0e6, "finite and >= 0")
    # Chebyshev orders above 20 are no fit: T_20 at the clip bound 1.5 is ~1e8
    _integer(where, "angle_order", doc["angle_order"], 0, 20)
    _integer(where, "order", doc["order"], 0, 20)
    _number(where, "clip", doc["clip"], 0.0, 100.0, "finite and > 0", lo_open=True)
    _number(where, "window_deg", doc["window_deg"], 0.0, 720.0, "finite and > 0", lo_open=True)
    _integer(where, "samples_per_cycle", doc["samples_per_cycle"], 1)
    if "lags_deg" in doc:
        _numbers(where, "lags_deg", doc["lags_deg"], 0.0, 360.0, "finite and > 0", lo_open=True)
    if "speed_power" in doc:
        _integer(where, "speed_power", doc["speed_power"], 1, 2)
    if "speed_order" in doc:
        _integer(where, "speed_order", doc["speed_order"], 0, 20)
    for key, hi, rule in (("driveline_hz", 500.0, "0 (none) or a mode in Hz"),
                          ("driveline_zeta", 0.999, "a damping ratio in [0, 1)"),
                          ("driveline_inertia_ratio", 1.0e3, "an inertia ratio >= 0")):
        if key in doc:
            _number(where, key, doc[key], 0.0, hi, rule)
    if "coupling" in doc:  # a nonlinear coupling (model/coupling.py FIELDS)
        from .coupling import FIELDS

        _numbers(where, "coupling", doc["coupling"], -1.0e9, 1.0e9, "finite", size=len(FIELDS))
    for key, bound in (("centre", MAX_INPUT_UNITS), ("half_range", MAX_INPUT_UNITS), ("coef", MAX_COEFFICIENT_BAR)):
        _weights(f"{where}: {key}", _array(where, key, doc[key], (None, None)), bound)
    if not np.all(np.asarray(doc["half_range"], dtype=np.float64) > 0):
        raise ModelFileError(f"{where}: half_range holds values <= 0; every half range must be > 0; {RETRAIN}")


_CHECKS = {"ragd": _check_network, "teacher_forced": _check_network, "physical_inverse": _check_physical_inverse,
           "average_cycle": _check_average_cycle, "inverse_model": _check_inverse_model,
           "lagged_inverse": _check_inverse_model}


def check_values(kind: str, doc: Mapping[str, Any], where: str) -> None:
    """Check the values of an estimator's document of ``kind`` as they stand in the file,
    before any conversion: finite numbers within the bounds above, integers that are JSON
    integers (not 6.5, "2" or true), non-empty lists, shapes that fit the architecture.

    Raises
    ------
    ModelFileError
        Naming ``where`` (the file and estimator), the key and its value, and what to do.
    """
    check = _CHECKS.get(kind)
    if check is None:
        return
    try:
        check(doc, where)
    except KeyError as exc:
        raise ModelFileError(f"{where}: missing entry {exc}; not a complete crankpress model file; {RETRAIN}") from None


# ---- bundles -----------------------------------------------------------------------

@dataclass(frozen=True)
class Slot:
    """Where one estimator of a bundle is stored.

    ``suffix``: file ``STEM<suffix>.json``; ``key``: ``None`` if the estimator's document is
    that file, else its entry in that file; ``field``: store only this entry of the document.
    """

    suffix: str
    key: str | None = None
    field: str | None = None


#: Storage of the estimators of a bundle, by kind (the layout of every bundle written so
#: far). RAGD is required, and its document is the bundle's main file ``STEM.json``.
BUNDLE_LAYOUT = {
    EstimatorKind.RAGD: Slot(""),
    EstimatorKind.TEACHER_FORCED: Slot(".teacher_forced"),
    EstimatorKind.PHYSICAL_INVERSE: Slot(".baselines", "physical_inverse"),
    EstimatorKind.AVERAGE_CYCLE: Slot(".baselines", "average_cycle_bar", "mean_cycle_bar"),
}
#: File of the shared entries; it also holds ``inputs`` and the documents of estimators
#: that have no slot, under ``estimators`` (name -> ``{"kind": ..., **to_dict()}``).
BASELINES_SUFFIX = ".baselines"
CURVES_SUFFIX = ".curves"


def _stem(path: PathLike) -> Path:
    p = Path(path)
    return p.with_suffix("") if p.suffix == ".json" else p


def _with(stem: Path, suffix: str) -> Path:
    return stem.with_name(stem.name + suffix)


def bundle_paths(stem: PathLike) -> list[Path]:
    """Every file a bundle at ``stem`` may have (the estimator files, their npz, baselines, curves)."""
    stem = _stem(stem)
    suffixes = {s.suffix for s in BUNDLE_LAYOUT.values() if s.key is None}
    paths = [p for suffix in suffixes for p in _paths(_with(stem, suffix))]
    return sorted(set(paths) | {_with(stem, BASELINES_SUFFIX + ".json"), _with(stem, CURVES_SUFFIX + ".json")})


def save_bundle_files(stem: PathLike, estimators: Mapping[EstimatorKind | str, Estimator], inputs: Iterable[str],
                      curves: dict[str, Any], provenance: dict[str, Any], *, sources: Inputs = (),
                      overwrite: bool = True) -> Path:
    """Write a bundle's files (plain JSON + npz, no pickle); returns the main JSON.

    Every file of the bundle appears together once all are written (atomically), or none;
    none may be one of ``sources`` (the training recording), and without ``overwrite``
    none may exist.

    Parameters
    ----------
    stem : str or Path
        ``STEM`` (a ``.json`` suffix is dropped).
    estimators : dict
        :class:`~crankpress.model.estimator.EstimatorKind` (or another name) -> estimator
        (``to_dict()`` and ``kind``); must hold RAGD. Written under the kinds' labels.
    inputs : sequence of str
        Input short names (``alpha``, ``omega``, ...).
    curves : dict
        Per-epoch training curves (plain data).
    provenance : dict
        Written into every estimator file of its own.
    """
    stem = _stem(stem)
    ragd = EstimatorKind.RAGD
    if ragd not in estimators or estimators[ragd].kind != ragd.value:
        raise ValueError(f"a bundle needs its {ragd.label!r} estimator (the main file)")
    shared: dict[str, Any] = {"inputs": list(inputs)}
    shared.update({s.key: None for s in BUNDLE_LAYOUT.values() if s.suffix == BASELINES_SUFFIX and s.key is not None})
    extra: dict[str, dict[str, Any]] = {}
    main = None
    files: dict[Path, bytes] = {}
    for name, est in estimators.items():
        slot = BUNDLE_LAYOUT.get(name) if isinstance(name, EstimatorKind) else None
        if slot is None or not isinstance(name, EstimatorKind) or name.class_kind != est.kind:
            extra[label_of(name)] = {"kind": est.kind, **_plain(est.to_dict())}
        elif slot.key is None:
            path, more = _document_files(_with(stem, slot.suffix), {**est.to_dict(), "provenance": _plain(provenance)})
            files.update(more)
            main = path if name is ragd else main
        else:
            doc = est.to_dict()
            shared[slot.key] = _plain(doc[slot.field] if slot.field else doc)
    if extra:
        shared["estimators"] = extra
    files[_with(stem, BASELINES_SUFFIX + ".json")] = json.dumps(shared, indent=1).encode()
    files[_with(stem, CURVES_SUFFIX + ".json")] = json.dumps(curves).encode()
    assert main is not None  # RAGD's slot is the main file, and RAGD is required
    files[main] = files.pop(main)  # moved into place last: a bundle without it does not load (a kill between)
    _write_files(files, sources, overwrite)
    return main


def _estimator(cls: type[Estimator], doc: object, file: Path, name: str) -> Estimator:
    """``cls.from_dict(doc)``; a malformed document is a ModelFileError naming the file and estimator."""
    if not isinstance(doc, dict):
        raise ModelFileError(f"{file}: estimator {name!r} is a JSON {type(doc).__name__}, expected an object")
    check_values(cls.kind, doc, f"{file}: estimator {name!r}")
    try:
        return cls.from_dict(doc)
    except ModelFileError:
        raise
    except (KeyError, TypeError, ValueError, IndexError, AttributeError, ArithmeticError) as exc:
        what = f"missing key {exc}" if isinstance(exc, KeyError) else f"{type(exc).__name__}: {exc}"
        raise ModelFileError(f"{file}: estimator {name!r} cannot be read ({what}); expected the file "
                             "`crankpress train` writes") from exc


def load_bundle_files(path: PathLike) -> tuple[dict[EstimatorKind | str, Estimator], tuple[str, ...] | None,
                                                dict[str, Any], dict[str, Any]]:
    """Inverse of :func:`save_bundle_files` (``path``: the main JSON or the stem).

    Returns
    -------
    estimators : dict
        :class:`~crankpress.model.estimator.EstimatorKind` (a name that is no kind's label:
        that name) -> estimator, in :data:`BUNDLE_LAYOUT` order, then the others.
    inputs : tuple or None
        ``None`` if the files do not say.
    curves, provenance : dict

    Raises
    ------
    ModelFileError
        The main file is missing or malformed, or an estimator is of an unknown kind.
    """
    from crankpress.model.estimator import estimator_kinds

    stem = _stem(path)
    kinds = estimator_kinds()
    base_path = _with(stem, BASELINES_SUFFIX + ".json")
    try:
        shared = loads_json(base_path.read_text()) if base_path.exists() else {}
    except (OSError, ValueError) as exc:
        raise ModelFileError(f"{base_path}: cannot read the bundle's baselines ({exc}); expected the JSON written "
                             "by `crankpress train`: copy the model's files again, or train it again") from exc
    if not isinstance(shared, dict):
        raise ModelFileError(f"{base_path}: a JSON {type(shared).__name__}, expected the bundle's baselines "
                             "(a JSON object); copy the model's files again, or train it again")
    estimators: dict[EstimatorKind | str, Estimator] = {}
    provenance: dict[str, Any] = {}
    for name, slot in BUNDLE_LAYOUT.items():
        if slot.key is None:
            file = _with(stem, slot.suffix + ".json")
            if name is not EstimatorKind.RAGD and not file.exists():
                continue
            doc = read_document(file)
            if name is EstimatorKind.RAGD:
                provenance = doc.get("provenance") or {}
            doc.setdefault("provenance", {})
            estimators[name] = _estimator(kinds[name.value], doc, file, name.label)
        elif shared.get(slot.key):
            value = shared[slot.key]
            estimators[name] = _estimator(kinds[name.value], {slot.field: value} if slot.field else value,
                                          base_path, name.label)
    others = shared.get("estimators") or {}
    if not isinstance(others, dict):
        raise ModelFileError(f"{base_path}: estimators is a {type(others).__name__}, expected a JSON object")
    for name, doc in others.items():
        if not isinstance(doc, dict) or doc.get("kind") not in kinds:
            raise ModelFileError(f"{base_path}: estimator {name!r} is of unknown kind "
                                 f"{doc.get('kind') if isinstance(doc, dict) else doc!r}")
        key = key_of(name)  # a kind's label names that kind (if the estimator is of it)
        key = key if isinstance(key, EstimatorKind) and key.class_kind == doc["kind"] else name
        estimators[key] = _estimator(kinds[doc["kind"]], {k: v for k, v in doc.items() if k != "kind"},
                                     base_path, name)
    curves_path = _with(stem, CURVES_SUFFIX + ".json")
    try:
        curves = loads_json(curves_path.read_text()) if curves_path.exists() else {}
    except (OSError, ValueError) as exc:
        raise ModelFileError(f"{curves_path}: cannot read the training curves ({exc}); restore {curves_path.name}, "
                             "train the model again, or remove the file (the curves are only shown, never used "
                             "to predict)") from exc
    inputs = shared.get("inputs") or None
    if inputs is not None:
        if not isinstance(inputs, list) or not all(isinstance(v, str) for v in inputs):
            raise ModelFileError(f"{base_path}: inputs is {inputs!r}; expected a list of input names "
                                 "such as [\"omega\", \"alpha\"]")
        inputs = tuple(inputs)
    return estimators, inputs, curves, provenance
