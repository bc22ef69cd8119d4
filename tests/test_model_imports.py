"""Loading model files imports only what the models need (the analyzer's memory before its first pose)."""

from __future__ import annotations

import json
import subprocess
import sys

PROBE = """
import hashlib, json, sys, zipfile
import numpy as np
from pagstream.analyzers.model_files import load_model, load_models
models = load_models()
unused = ("pytest", "sklearn.utils._testing", "sklearn.datasets", "sklearn.gaussian_process", "sklearn.neural_network")
loaded = sorted(m for m in unused if m in sys.modules)
import skops.io as sio
from sklearn.neighbors import KNeighborsClassifier
src = zipfile.ZipFile(sys.argv[1])
meta = json.loads(src.read("meta.json"))
est = KNeighborsClassifier(n_neighbors=1).fit(np.zeros((2, 3)), [0, 1])
blob = sio.dumps({"estimator": est, "tracker": None, "scorer": None})
meta["estimators_sha256"] = hashlib.sha256(blob).hexdigest()
with zipfile.ZipFile(sys.argv[2], "w") as out:
    out.writestr("meta.json", json.dumps(meta))
    out.writestr("estimators.skops", blob)
try:
    load_model(sys.argv[2])
    refused = ""
except Exception as err:
    refused = str(err)
print(json.dumps({"tasks": sorted(models), "loaded": loaded, "refused": refused}))
"""


def test_loading_models_imports_no_test_tools_and_no_unused_estimators(tmp_path):
    from pagstream.analyzers.model_files import DEFAULT_MODELS

    outcome = DEFAULT_MODELS / "outcome.pagmodel"
    knn = tmp_path / "knn.pagmodel"
    r = subprocess.run(
        [sys.executable, "-c", PROBE, str(outcome), str(knn)], capture_output=True, text=True, timeout=120, cwd="/"
    )
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout.strip().splitlines()[-1])
    assert res["tasks"] == ["behavior", "kind", "outcome"]
    # skops lists its trusted estimators by importing every scikit-learn module (and pytest)
    assert res["loaded"] == []
    # an estimator outside the families pagstream builds models from is not trusted
    assert res["refused"].startswith(f"{knn}: refusing to load types that are not trusted: sklearn.neighbors")
