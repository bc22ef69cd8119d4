"""Model files that load without running code: a zip of ``meta.json`` and a skops archive.

* Never pickle: the estimators are stored with ``skops.io``, and loading trusts exactly the
  pagstream classes listed in ``TRUSTED`` besides scikit-learn's and numpy's own types; any other
  type in the archive is refused. The scikit-learn estimators trusted are those of the families
  pagstream builds models from (``SKLEARN_FAMILIES``), not every estimator: skops lists the trusted
  estimators when ``skops.io`` is imported by walking and importing all of scikit-learn (and,
  through its test helpers, pytest when installed), ~12 MB of an analyzer's memory for modules
  it never uses, so ``skops.io`` is imported with that list narrowed (``_import_skops_io``).
* ``meta.json`` records the task, encoder, base, step, features, classes, parameters, library
  versions, a hash of the training data and the SHA-256 of the skops archive, which is checked
  on load (a modified archive is refused). Its fields' types are checked before use.
* Bounded: a model file above ``MAX_MODEL_FILE`` is refused before it is read, and every zip
  member (of the model file, and inside the skops archive, which is a zip too) whose declared size
  is above its cap is refused before it is decompressed; members are read in blocks with the cap
  enforced on the bytes actually produced.
"""

from __future__ import annotations

import hashlib
import importlib
import io
import json
import math
import os
import struct
import zipfile
import zlib
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
import sklearn
import skops

import pagstream
from pagstream.dcc import BASE_SIZES
from pagstream.encoders import STEP_RANGE
from pagstream.errors import ModelError
from pagstream.recorders.outputs import replacing
from pagstream.recordings import MODELS
from pagstream.task import Task, check_fields
from pagstream.training import TaskModel

__all__ = ["FORMAT", "TRUSTED", "save_model", "load_model", "load_models", "check_fit", "DEFAULT_MODELS"]

FORMAT = "pagstream-model/2"
TRUSTED = [
    "pagstream.features.SymbolAligner",
    "pagstream.features.NgramHistogram",
    "pagstream.features.PhaseHistogram",
    "pagstream.features.EditDistanceClassifier",
    "pagstream.classifiers.BehaviorTracker",
    "pagstream.classifiers.OutcomeScorer",
    "pagstream.classifiers.SegmentForest",
    "sklearn.dummy.DummyClassifier",
    "pagstream.kind.KindClassifier",
    "pagstream.kind.TreeEnsemble",
]
SKLEARN_FAMILIES = (
    "sklearn.dummy",
    "sklearn.ensemble",
    "sklearn.linear_model",
    "sklearn.pipeline",
    "sklearn.preprocessing",
    "sklearn.svm",
    "sklearn.tree",
)
"""scikit-learn modules whose public estimators a model file may hold (pagstream's pipelines,
scalers, linear models, SVMs, forests and the dummy fallback); modules pagstream imports anyway."""
DEFAULT_MODELS = MODELS
MAX_MODEL_FILE = 16 * 2**20
"""Largest model file read (bytes). The bundled models are 6-15 KB; their skops archives deflate ~10x,
so a file this big would already hold more than ``MAX_ESTIMATORS``."""
MAX_META_JSON = 2**20
"""Largest ``meta.json`` (bytes); ours are under 1 KB."""
MAX_ESTIMATORS = 128 * 2**20
"""Largest uncompressed skops archive, and largest total of the members inside it, counting a member
once per reference to it in its ``schema.json`` (bytes). The bundled archives are 50-120 KB: this is
~1000x headroom, while a 2 MB file holding a 2 GiB member (or a skops archive whose member declares
2 GiB) is refused before anything is decompressed."""
MAX_SKOPS_MEMBERS = 10_000
"""Most members a skops archive may have (the bundled ones have 17-98)."""
MAX_ZIP_DIRECTORY = 2 * 2**20
"""Largest zip central directory parsed (bytes; ~100 per member, so room for ``MAX_SKOPS_MEMBERS``):
``zipfile`` parses the whole directory on opening, ~5 us per entry, so this bounds that time too."""
_ZIP_METHODS = {zipfile.ZIP_STORED: "stored", zipfile.ZIP_DEFLATED: "deflated"}
_ZIP_ERRORS = (zipfile.BadZipFile, zlib.error, EOFError, RuntimeError, NotImplementedError, OSError, ValueError)
_FEATURES = {
    "behavior": "segment grammar, symbol frequencies in 1, 2 or 4 parts (by CV) and extras: duration_s, path_m, "
    "start_m; a random forest",
    "outcome": "whole-run grammar, symbol frequencies in 8 equal parts of the path, linear SVM",
    "kind": "failed run's task-frame pose change (at first contact, at the end, between; per-axis extremes; "
    "last 3 mm direction), path and duration per part, grammar profile in 4 parts; a random forest per signed axis",
}


def _family_estimators() -> list[tuple[str, type]]:
    """``(name, class)`` of the public, concrete estimators of ``SKLEARN_FAMILIES``, sorted by name:
    what ``sklearn.utils.all_estimators`` returns, for those modules only."""
    from sklearn.base import BaseEstimator

    found = set()
    for module in SKLEARN_FAMILIES:
        mod = importlib.import_module(module)
        for name in getattr(mod, "__all__", ()):
            cls = getattr(mod, name, None)
            if isinstance(cls, type) and issubclass(cls, BaseEstimator) and not getattr(cls, "__abstractmethods__", ()):
                found.add((name, cls))
    return sorted(found, key=lambda e: e[0])


def _import_skops_io():
    """``skops.io``, imported with scikit-learn's ``all_estimators`` standing for those of
    ``SKLEARN_FAMILIES`` (skops calls it once, at import, for its default trusted types); the real
    function is put back at once. If ``skops.io`` was already imported, it is returned as it is."""
    import sys

    if "skops.io" in sys.modules:
        return sys.modules["skops.io"]
    import sklearn.utils

    real = sklearn.utils.all_estimators
    sklearn.utils.all_estimators = lambda type_filter=None: _family_estimators()
    try:
        return importlib.import_module("skops.io")
    finally:
        sklearn.utils.all_estimators = real


sio = _import_skops_io()


def _minor(version: str) -> str:
    return ".".join(version.split(".")[:2])


def save_model(model: TaskModel, path: str | os.PathLike) -> dict[str, Any]:
    """Write ``model`` to ``path`` (in place only once complete); returns the metadata written."""
    payload = {"estimator": model.estimator, "tracker": model.tracker, "scorer": model.scorer}
    blob = sio.dumps(payload)
    meta = {
        "format": FORMAT,
        "task": model.task,
        "encoder": model.encoder,
        "base": model.base,
        "step_m": model.step,
        "features": _FEATURES[model.task],
        "extras": model.extras,
        "classes": model.classes,
        "params": {k: (v.item() if isinstance(v, np.generic) else v) for k, v in model.params.items()},
        "n_samples": model.n_samples,
        "training_data_sha256": model.data_sha256,
        "outcome_threshold": model.scorer.threshold if model.scorer else None,
        "robot_task": model.robot_task.to_json() if model.robot_task else None,
        "kind_settings": asdict(model.kind_settings) if model.kind_settings is not None else None,
        "versions": {
            "pagstream": pagstream.__version__,
            "scikit-learn": sklearn.__version__,
            "numpy": np.__version__,
            "skops": skops.__version__,
        },
        "estimators_sha256": hashlib.sha256(blob).hexdigest(),
    }
    with replacing(path) as tmp:  # OutputError naming ``path``; an older model there is kept until this one is whole
        with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED) as z:
            z.writestr("meta.json", json.dumps(meta, indent=2))
            z.writestr("estimators.skops", blob)
    return meta


def _mib(n: int) -> str:
    return f"{n / 2**20:.1f}".removesuffix(".0")


def _size(n: int, cap: int) -> str:
    """``n`` bytes in MiB, or in bytes when it would round to the cap it exceeds."""
    return f"{n} bytes" if _mib(n) == _mib(cap) else f"{_mib(n)} MiB"


def _open_zip(data: bytes, where: str) -> zipfile.ZipFile:
    """``zipfile.ZipFile`` over ``data``, after checking the size of its central directory (read from the
    end record the way zipfile finds it, zip64 included) so that opening it is quick."""
    i = len(data) - 22
    if i < 0 or data[i : i + 4] != b"PK\x05\x06":
        i = data.rfind(b"PK\x05\x06", max(0, len(data) - 22 - 65535))
    if i >= 0 and len(data) - i >= 22:
        (size,) = struct.unpack_from("<I", data, i + 12)
        j = i - 20  # a zip64 end-of-directory locator, and the zip64 record before it, replace the sizes
        if j >= 56 and data[j : j + 4] == b"PK\x06\x07" and data[j - 56 : j - 52] == b"PK\x06\x06":
            (size,) = struct.unpack_from("<Q", data, j - 56 + 40)
        if size > MAX_ZIP_DIRECTORY:
            raise ModelError(
                f"{where}: zip directory of {_mib(size)} MiB, above the {_mib(MAX_ZIP_DIRECTORY)} MiB limit"
            )
    return zipfile.ZipFile(io.BytesIO(data))


def _check_member(info: zipfile.ZipInfo, cap: int, where: str) -> None:
    """ModelError unless ``info`` is a stored or deflated member declaring at most ``cap`` bytes."""
    if info.compress_type not in _ZIP_METHODS:
        raise ModelError(f"{where} uses zip compression method {info.compress_type}; only stored or deflated is read")
    if info.flag_bits & 0x1:
        raise ModelError(f"{where} is encrypted")
    if info.file_size > cap:
        raise ModelError(f"{where} declares {_size(info.file_size, cap)} uncompressed, above the {_mib(cap)} MiB limit")


def _read_member(z: zipfile.ZipFile, member: str, cap: int, where: str, keep: bool = True) -> bytes:
    """A zip member, decompressed in 1 MiB blocks with ``cap`` enforced on the bytes produced."""
    info = z.getinfo(member)
    _check_member(info, cap, where)
    parts, total = [], 0
    with z.open(info) as f:
        while block := f.read(2**20):  # zipfile stops at the declared size; the cap is a second bound
            total += len(block)
            if total > cap:
                raise ModelError(f"{where} decompresses to more than the {_mib(cap)} MiB limit")
            if keep:
                parts.append(block)
    return b"".join(parts)


def _check_skops_archive(blob: bytes, name: str) -> None:
    """ModelError before skops decompresses anything if the skops archive (a zip) could expand past
    ``MAX_ESTIMATORS``: by its members' declared sizes, by their actual sizes, or by ``schema.json``
    referring to the same member many times (skops reads a member once per reference)."""
    where = f"{name}: estimators.skops"
    with _open_zip(blob, where) as z:
        infos = z.infolist()
        if len(infos) > MAX_SKOPS_MEMBERS:
            raise ModelError(f"{where} has {len(infos)} members, above the limit of {MAX_SKOPS_MEMBERS}")
        total = 0
        for info in infos:
            _check_member(info, MAX_ESTIMATORS, f"{where}: {info.filename}")
            total += info.file_size
        if total > MAX_ESTIMATORS:
            raise ModelError(
                f"{where}: members declare {_mib(total)} MiB in all, above the {_mib(MAX_ESTIMATORS)} MiB limit"
            )
        for info in infos:  # a header that lies about a size is caught here, within the caps
            _read_member(z, info.filename, info.file_size, f"{where}: {info.filename}", keep=False)
        sizes = {i.filename: i.file_size for i in infos}
        if "schema.json" not in sizes:
            raise ModelError(f"{where} has no schema.json")
        schema = json.loads(_read_member(z, "schema.json", MAX_ESTIMATORS, f"{where}: schema.json"))
    referenced, stack = 0, [schema]
    while stack:  # every node is visited once: the JSON is a tree
        node = stack.pop()
        if isinstance(node, dict):
            ref = node.get("file")
            if isinstance(ref, str) and ref in sizes:
                referenced += sizes[ref]
            stack.extend(node.values())
        elif isinstance(node, list):
            stack.extend(node)
    if referenced > MAX_ESTIMATORS:
        raise ModelError(
            f"{where}: schema.json refers to {_mib(referenced)} MiB of members, "
            f"above the {_mib(MAX_ESTIMATORS)} MiB limit"
        )


def _show(v: Any) -> str:
    try:
        text = json.dumps(v)
    except (ValueError, RecursionError):
        text = f"a {type(v).__name__}"
    return text if len(text) <= 60 else text[:57] + "..."


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


_META_FIELDS: dict[str, tuple[bool, Any, str]] = {  # field: (required, check, what it must be)
    "task": (True, lambda v: isinstance(v, str) and v in _FEATURES, f"one of {', '.join(_FEATURES)}"),
    "encoder": (True, lambda v: isinstance(v, str) and v.lower() in ("aff", "ff"), "'AFF' or 'FF'"),
    "base": (True, lambda v: _is_int(v) and v in BASE_SIZES.values(), "7, 19 or 91"),
    "step_m": (
        True,
        lambda v: _is_number(v) and STEP_RANGE[0] <= v <= STEP_RANGE[1],
        f"{STEP_RANGE[0]:g} to {STEP_RANGE[1]:g} m",
    ),
    "classes": (True, lambda v: isinstance(v, list) and v and all(isinstance(c, str) for c in v), "a list of names"),
    "extras": (True, lambda v: isinstance(v, bool), "true or false"),
    "params": (False, lambda v: isinstance(v, dict), "an object"),
    "n_samples": (False, lambda v: _is_int(v) and v >= 0, "a count"),
    "training_data_sha256": (False, lambda v: isinstance(v, str), "a hex string"),
    "outcome_threshold": (False, lambda v: v is None or _is_number(v), "a number or null"),
    "estimators_sha256": (True, lambda v: isinstance(v, str), "a hex string"),
}


def _check_meta(meta: Any, name: str) -> dict[str, Any]:
    """``meta`` if it is an object whose fields have the types ``load_model`` uses; else ModelError."""
    if not isinstance(meta, dict):
        raise ModelError(f"{name}: meta.json holds a JSON {type(meta).__name__}, not an object")
    if meta.get("format") != FORMAT:
        fmt = meta.get("format")
        raise ModelError(f"{name}: model format {fmt!r:.60}, this pagstream reads {FORMAT!r}; retrain")
    versions = meta.get("versions")
    if not isinstance(versions, dict) or not isinstance(versions.get("scikit-learn"), str):
        raise ModelError(f"{name}: meta.json field 'versions' must be an object with a 'scikit-learn' version string")
    check_fields(meta, _META_FIELDS, f"{name}: meta.json", show=_show)
    return meta


def _read_model_file(name: str) -> tuple[dict[str, Any], bytes]:
    """``(meta, skops blob)`` of a model file, every size bounded before it is read or inflated."""
    try:
        with open(name, "rb") as f:
            size = os.fstat(f.fileno()).st_size
            if size > MAX_MODEL_FILE:
                raise ModelError(
                    f"{name}: {_size(size, MAX_MODEL_FILE)}, "
                    f"above the {_mib(MAX_MODEL_FILE)} MiB limit for a model file"
                )
            raw = f.read(MAX_MODEL_FILE + 1)
    except OSError as err:
        raise ModelError(f"{name}: cannot read model file ({err.strerror or err})") from err
    if len(raw) > MAX_MODEL_FILE:
        raise ModelError(f"{name}: above the {_mib(MAX_MODEL_FILE)} MiB limit for a model file")
    if raw[:2] in (b"\x80\x03", b"\x80\x04", b"\x80\x05") or raw[:1] == b"\x80":
        raise ModelError(
            f"{name}: this is a pickle; pagstream never unpickles (it could run code). Retrain with pagstream train"
        )
    try:
        with _open_zip(raw, name) as z:
            meta_bytes = _read_member(z, "meta.json", MAX_META_JSON, f"{name}: meta.json")
            blob = _read_member(z, "estimators.skops", MAX_ESTIMATORS, f"{name}: estimators.skops")
    except (KeyError, *_ZIP_ERRORS) as err:
        raise ModelError(f"{name}: not a pagstream model file ({type(err).__name__}: {err})") from err
    try:
        meta = json.loads(meta_bytes)
    except (ValueError, RecursionError) as err:  # ValueError covers bad UTF-8
        raise ModelError(f"{name}: meta.json is not valid JSON ({type(err).__name__}: {str(err)[:80]})") from err
    return _check_meta(meta, name), blob


def _load_estimators(blob: bytes, name: str) -> dict[str, Any]:
    """The skops payload, after checking the archive's shape and that it holds only trusted types."""
    try:
        _check_skops_archive(blob, name)
    except (KeyError, RecursionError, *_ZIP_ERRORS) as err:
        raise ModelError(f"{name}: unreadable estimators ({type(err).__name__}: {str(err)[:120]})") from err
    try:
        untrusted = set(sio.get_untrusted_types(data=blob)) - set(TRUSTED)
    except Exception as err:
        raise ModelError(f"{name}: unreadable estimators ({type(err).__name__}: {err})") from err
    if untrusted:
        raise ModelError(f"{name}: refusing to load types that are not trusted: {', '.join(sorted(untrusted))}")
    try:
        payload = sio.loads(blob, trusted=TRUSTED)
    except Exception as err:
        raise ModelError(f"{name}: unreadable estimators ({type(err).__name__}: {err})") from err
    if not isinstance(payload, dict) or "estimator" not in payload:
        raise ModelError(f"{name}: the estimators are a {type(payload).__name__}, not pagstream's estimator record")
    return payload


def load_model(path: str | os.PathLike) -> TaskModel:
    """Read a model file; ModelError (naming the file) if it is not one, was modified, or is incompatible."""
    name = os.fspath(path)
    meta, blob = _read_model_file(name)
    trained = meta["versions"]["scikit-learn"]
    if _minor(trained) != _minor(sklearn.__version__):
        raise ModelError(
            f"{name}: trained with scikit-learn {trained:.40}, this is {sklearn.__version__}; "
            "retrain with pagstream train"
        )
    if hashlib.sha256(blob).hexdigest() != meta["estimators_sha256"]:
        raise ModelError(f"{name}: the estimators do not match the hash in meta.json (file modified); refusing to load")
    payload = _load_estimators(blob, name)
    _check_classes(meta["classes"], payload, name)
    if payload.get("tracker") is not None:  # a tracker of an older feature layout: refused here, not per symbol
        try:
            payload["tracker"].kernel_parts()
            payload["tracker"].pause_rule()
        except ModelError as e:
            raise ModelError(f"{name}: {e}") from None
    robot_task = Task.from_json(meta["robot_task"], f"{name}: meta.json") if meta.get("robot_task") else None
    named = sorted(robot_task.behaviors) if robot_task is not None else None
    if named is not None and meta["task"] == "behavior" and named != sorted(meta["classes"]):
        raise ModelError(
            f"{name}: meta.json robot_task behaviors {_show(list(robot_task.behaviors))} are not the model's classes "
            f"{_show(meta['classes'])} (file modified); refusing to load"
        )
    if robot_task is not None and not math.isclose(robot_task.step, meta["step_m"], rel_tol=1e-9):
        raise ModelError(
            f"{name}: meta.json field 'step_m' is {meta['step_m']:g}, expected the robot_task step, "
            f"{robot_task.step:g} m (the step the model was trained with)"
        )
    return TaskModel(
        task=meta["task"],
        encoder=meta["encoder"],
        base=int(meta["base"]),
        step=float(meta["step_m"]),
        estimator=payload["estimator"],
        classes=list(meta["classes"]),
        extras=bool(meta["extras"]),
        params=dict(meta.get("params", {})),
        tracker=payload.get("tracker"),
        scorer=payload.get("scorer"),
        n_samples=int(meta.get("n_samples", 0)),
        data_sha256=meta.get("training_data_sha256", ""),
        robot_task=robot_task,
        kind_settings=_kind_settings(meta.get("kind_settings"), name),
        path=name,
    )


def _check_classes(classes: list[str], payload: dict[str, Any], name: str) -> None:
    """ModelError unless ``meta.json``'s classes are the estimators' (meta.json is not under the hash:
    names edited there would mislabel every prediction)."""
    own = getattr(payload["estimator"], "classes_", None)
    states = getattr(payload.get("tracker"), "states_", None)
    if own is not None and list(map(str, own)) != classes:
        raise ModelError(
            f"{name}: meta.json classes {_show(classes)} are not the estimator's {_show(list(map(str, own)))} "
            "(file modified); refusing to load"
        )
    if states is not None and not set(map(str, states)) <= set(classes):  # a behavior with no symbol has no state
        raise ModelError(
            f"{name}: meta.json classes {_show(classes)} do not hold the tracker's {_show(list(map(str, states)))} "
            "(file modified); refusing to load"
        )


def _kind_settings(d: Any, name: str):
    """``KindSettings`` from ``meta.json`` (None when absent); ModelError naming the field if malformed."""
    if d is None:
        return None
    from pagstream.kind import KindSettings

    ok = (
        isinstance(d, dict)
        and set(d) == {"max_speed", "max_jump", "base", "n_phases"}
        and (d["max_speed"] is None or (_is_number(d["max_speed"]) and d["max_speed"] > 0))
        and _is_number(d["max_jump"])
        and d["max_jump"] > 0
        and _is_int(d["base"])
        and d["base"] in BASE_SIZES.values()
        and _is_int(d["n_phases"])
        and 1 <= d["n_phases"] <= 64
    )
    if not ok:
        raise ModelError(
            f"{name}: meta.json field 'kind_settings' is {_show(d)}, expected "
            "max_speed, max_jump (positive numbers), base (7, 19 or 91) and n_phases (1-64)"
        )
    return KindSettings(**d)


def load_models(paths: list[str | os.PathLike] | None = None) -> dict[str, TaskModel]:
    """Models by task from files or folders of ``*.pagmodel`` (default: the bundled models)."""
    files: list[Path] = []
    for p in map(Path, paths or [DEFAULT_MODELS]):
        files.extend(sorted(p.glob("*.pagmodel")) if p.is_dir() else [p])
    if not files:
        raise ModelError(f"no model files (*.pagmodel) in {', '.join(map(str, paths or [DEFAULT_MODELS]))}")
    out: dict[str, TaskModel] = {}
    for f in files:
        m = load_model(f)
        out[m.task] = m
    encs = {(m.encoder, m.base, m.step) for m in out.values()}
    if len(encs) > 1:
        raise ModelError(
            f"models disagree on encoder/base/step: {sorted(encs)} "
            "(train them with the same --encoder, --base and --step)"
        )
    return out


def check_fit(models: dict[str, TaskModel], runs, *, strict: bool = False) -> list[str]:
    """Warn (once per mismatch, naming the model) when ``runs`` do not fit what the models were
    trained on; ModelError instead with ``strict``. Returns the warnings."""
    import logging

    said = []
    for name, m in sorted(models.items()):
        if m.robot_task is None:
            continue
        for why in m.robot_task.mismatches(runs):
            said.append(f"the {name} model{f' ({m.path})' if m.path else ''} does not fit these recordings: {why}")
    if said and strict:
        raise ModelError(said[0] + " (--strict)")
    for line in said:
        logging.getLogger("pagstream").warning("%s", line)
    return said
