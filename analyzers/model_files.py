"""Model files that load without running code: a zip of ``meta.json`` and a skops archive.

* Never pickle: the estimators are stored with ``skops.io``, and loading trusts exactly the
  pagstream classes listed in ``TRUSTED`` besides scikit-learn's and numpy's own types; any other
  type in the archive is refused.
* ``meta.json`` records the task, encoder, base, step, features, classes, parameters, library
  versions, a hash of the training data and the SHA-256 of the skops archive, which is checked
  on load (a modified archive is refused).
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import sklearn
import skops
import skops.io as sio

import pagstream
from pagstream.errors import ModelError
from pagstream.recordings import MODELS
from pagstream.training import TaskModel

__all__ = ["FORMAT", "TRUSTED", "save_model", "load_model", "load_models", "DEFAULT_MODELS"]

FORMAT = "pagstream-model/1"
TRUSTED = [
    "pagstream.features.SymbolAligner",
    "pagstream.features.NgramHistogram",
    "pagstream.features.PhaseHistogram",
    "pagstream.features.EditDistanceClassifier",
    "pagstream.classifiers.BehaviorTracker",
    "pagstream.classifiers.OutcomeScorer",
]
DEFAULT_MODELS = MODELS
_FEATURES = {
    "behavior": "segment grammar, edit-distance 1-NN, extras: duration_s, path_m, start_m (weight by CV)",
    "outcome": "whole-run grammar, symbol frequencies in 8 equal parts of the path, linear SVM",
    "kind": "failed run's grammar, symbol frequencies in 4 equal parts of the path, linear SVM",
}


def _minor(version: str) -> str:
    return ".".join(version.split(".")[:2])


def save_model(model: TaskModel, path: str | os.PathLike) -> dict[str, Any]:
    """Write ``model`` to ``path``; returns the metadata written."""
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
        "versions": {
            "pagstream": pagstream.__version__,
            "scikit-learn": sklearn.__version__,
            "numpy": np.__version__,
            "skops": skops.__version__,
        },
        "estimators_sha256": hashlib.sha256(blob).hexdigest(),
    }
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as z:
        z.writestr("meta.json", json.dumps(meta, indent=2))
        z.writestr("estimators.skops", blob)
    return meta


def load_model(path: str | os.PathLike) -> TaskModel:
    """Read a model file; ModelError (naming the file) if it is not one, was modified, or is incompatible."""
    name = os.fspath(path)
    try:
        with open(name, "rb") as f:
            raw = f.read()
    except OSError as err:
        raise ModelError(f"{name}: cannot read model file ({err.strerror or err})") from err
    if raw[:2] in (b"\x80\x03", b"\x80\x04", b"\x80\x05") or raw[:1] == b"\x80":
        raise ModelError(
            f"{name}: this is a pickle; pagstream never unpickles (it could run code). Retrain with pagstream train"
        )
    try:
        with zipfile.ZipFile(io.BytesIO(raw)) as z:
            meta = json.loads(z.read("meta.json"))
            blob = z.read("estimators.skops")
    except (zipfile.BadZipFile, KeyError, ValueError) as err:
        raise ModelError(f"{name}: not a pagstream model file ({err})") from err
    if meta.get("format") != FORMAT:
        raise ModelError(f"{name}: model format {meta.get('format')!r}, this pagstream reads {FORMAT!r}; retrain")
    trained = meta.get("versions", {}).get("scikit-learn", "?")
    if _minor(trained) != _minor(sklearn.__version__):
        raise ModelError(
            f"{name}: trained with scikit-learn {trained}, this is {sklearn.__version__}; retrain with pagstream train"
        )
    if hashlib.sha256(blob).hexdigest() != meta.get("estimators_sha256"):
        raise ModelError(f"{name}: the estimators do not match the hash in meta.json (file modified); refusing to load")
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
    )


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
        raise ModelError(f"models disagree on encoder/base/step: {sorted(encs)}")
    return out
