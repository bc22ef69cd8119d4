"""Training, safe model files, the rolling classifier and the evaluate command."""

import io
import json
import pickle
import zipfile

import numpy as np
import pytest
import skops.io as sio
from sklearn.pipeline import make_pipeline
from sklearn.preprocessing import FunctionTransformer

from pagstream import ModelError
from pagstream.analyzers.evaluate import data_sets, load_labelled
from pagstream.analyzers.model_files import DEFAULT_MODELS, load_model, load_models, save_model
from pagstream.classifiers import RollingClassifier
from pagstream.cli import main
from pagstream.dataset import feature_matrix, task_samples
from pagstream.features import pad_grammars
from pagstream.training import fit_task


@pytest.fixture(scope="module")
def runs(bundled):
    return load_labelled(bundled)


@pytest.fixture(scope="module")
def outcome_file(tmp_path_factory, bundled):
    out = tmp_path_factory.mktemp("models") / "outcome.pagmodel"
    assert main(["train", *map(str, bundled), "--task", "outcome", "-o", str(out)]) == 0
    return out


def test_model_file_round_trip_gives_identical_predictions(runs, outcome_file, tmp_path):
    model = load_model(outcome_file)
    assert model.task == "outcome" and model.encoder == "AFF" and model.base == 19 and model.step == 0.001
    X, _, _ = feature_matrix(task_samples(runs, "outcome"))
    again = fit_task(runs, "outcome", encoder="AFF", base=19, step=0.001)
    assert (model.estimator.predict(X) == again.estimator.predict(X)).all()
    save_model(again, tmp_path / "b.pagmodel")
    back = load_model(tmp_path / "b.pagmodel")
    assert (back.estimator.decision_function(X) == again.estimator.decision_function(X)).all()
    assert back.scorer.threshold == again.scorer.threshold and back.data_sha256 == again.data_sha256
    meta = json.loads(zipfile.ZipFile(outcome_file).read("meta.json"))
    for key in ("encoder", "base", "step_m", "features", "classes", "versions", "training_data_sha256"):
        assert key in meta
    assert set(meta["versions"]) == {"pagstream", "scikit-learn", "numpy", "skops"}


def _rewrite(src, dest, meta_change=None, blob=None, fix_hash=False):
    import hashlib

    z = zipfile.ZipFile(src)
    meta = json.loads(z.read("meta.json"))
    data = blob if blob is not None else z.read("estimators.skops")
    if meta_change:
        meta_change(meta)
    if fix_hash:
        meta["estimators_sha256"] = hashlib.sha256(data).hexdigest()
    with zipfile.ZipFile(dest, "w") as out:
        out.writestr("meta.json", json.dumps(meta))
        out.writestr("estimators.skops", data)
    return dest


def test_tampered_pickled_and_incompatible_files_are_refused(outcome_file, tmp_path):
    blob = zipfile.ZipFile(outcome_file).read("estimators.skops")
    # a modified archive: one byte of the estimators changed
    buf = io.BytesIO(blob)
    with zipfile.ZipFile(buf) as inner:
        names = inner.namelist()
        parts = {n: inner.read(n) for n in names}
    victim = next(n for n in names if n.endswith(".json"))
    parts[victim] = parts[victim].replace(b"0", b"1", 1)
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w") as z2:
        for n, d in parts.items():
            z2.writestr(n, d)
    with pytest.raises(ModelError, match="file modified"):
        load_model(_rewrite(outcome_file, tmp_path / "tampered.pagmodel", blob=out.getvalue()))
    # a pickle, whatever it claims to be
    (tmp_path / "evil.pagmodel").write_bytes(pickle.dumps({"estimator": None}))
    with pytest.raises(ModelError, match="never unpickles"):
        load_model(tmp_path / "evil.pagmodel")

    # another library version
    def older(meta):
        meta["versions"]["scikit-learn"] = "0.24.2"

    with pytest.raises(ModelError, match="trained with scikit-learn 0.24.2"):
        load_model(_rewrite(outcome_file, tmp_path / "old.pagmodel", meta_change=older))
    # an archive that would run a function on load, with a consistent hash: refused by type
    evil = sio.dumps({"estimator": make_pipeline(FunctionTransformer(print)), "tracker": None, "scorer": None})
    with pytest.raises(ModelError, match="not trusted"):
        load_model(_rewrite(outcome_file, tmp_path / "untrusted.pagmodel", blob=evil, fix_hash=True))
    with pytest.raises(ModelError, match="not a pagstream model file"):
        (tmp_path / "junk.pagmodel").write_bytes(b"PK junk")
        load_model(tmp_path / "junk.pagmodel")


def test_bad_model_file_is_one_line_exit_2(tmp_path, capsys, bundled):
    (tmp_path / "evil.pagmodel").write_bytes(pickle.dumps(1))
    assert main(["evaluate", str(bundled[0]), "--model", str(tmp_path / "evil.pagmodel")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "evil.pagmodel" in err[0]


def test_rolling_final_answer_equals_the_offline_classifier(runs):
    models = load_models()
    rc = RollingClassifier.from_models(models)
    offline = models["outcome"].estimator
    for lr in runs:
        for s, t in zip(lr.grammar.symbol.tolist(), lr.grammar.time.tolist(), strict=True):
            (ann,) = rc.push(s, t)
            assert set(ann.behavior_scores) == set(rc.tracker.states_)
            assert abs(sum(ann.behavior_scores.values()) - 1) < 1e-9
        (final,) = rc.flush()
        assert final.final and final.outcome == offline.predict(pad_grammars([lr.grammar.symbol]))[0], lr.run.run_id
    assert rc.predict_one() is None, "flush starts a new run"


def test_rolling_outcome_score_equals_the_prefix_model_on_every_scored_prefix(runs):
    models = load_models()
    rc = RollingClassifier.from_models(models)
    scorer = models["outcome"].scorer
    checked = 0
    for lr in runs[:8]:
        symbols = lr.grammar.symbol
        for k, (s, t) in enumerate(zip(symbols.tolist(), lr.grammar.time.tolist(), strict=True)):
            (ann,) = rc.push(s, t)
            if (k + 1) % rc.score_every == 0:
                assert ann.outcome_score == scorer.score(symbols[: k + 1]), (lr.run.run_id, k)
                checked += 1
        rc.flush()
    assert checked > 100


def test_model_trained_on_sim_failures_and_real_successes_does_not_call_every_long_run_a_success(runs):
    model = fit_task(data_sets(runs, "behavior")["BC"], "outcome", encoder="AFF", base=19, step=0.001)
    real_failures = task_samples(data_sets(runs, "behavior")["F"], "outcome")
    assert len(real_failures) == 6 and min(s.duration_s for s in real_failures) >= 10 - 1e-9
    X, _, _ = feature_matrix(real_failures)
    flagged = int((model.estimator.predict(X) == "failure").sum())
    assert flagged >= 4, f"only {flagged} of 6 real (long) failures flagged"
    # and it is not a length rule: a success is still a success
    Xc, _, _ = feature_matrix(task_samples(data_sets(runs, "behavior")["C"], "outcome"))
    assert (model.estimator.predict(Xc) == "success").mean() >= 0.9


def test_evaluate_model_and_online_on_the_bundled_models(bundled, evaluation):
    res, _ = evaluation
    for task in ("behavior", "outcome", "kind"):
        m = res["models"][task]
        assert sum(map(sum, m["confusion"])) == m["n"]
        assert 0 <= m["balanced_accuracy"] <= 1
    on = res["online"]
    assert on["runs"] == len(bundled)
    assert on["final_outcome_accuracy"] == pytest.approx(res["models"]["outcome"]["accuracy"])
    assert 0.5 < on["frame_accuracy_by_source"]["real_success"] <= 1 and 0 <= on["false_alarm_rate"] <= 1
    assert on["transitions_detected"] > 0


def test_protocol_table_covers_every_set_and_method(evaluation):
    rows = evaluation[0]["protocol"]["rows"]
    cells = {(r["encoder"], r["task"], r["dataset"]) for r in rows}
    for enc in ("FF", "AFF"):
        for ds in ("C", "B", "F", "BC", "CF", "BCF"):
            assert (enc, "behavior", ds) in cells
        for ds in ("BC", "CF", "BCF"):
            assert (enc, "outcome", ds) in cells
    methods = {r["method"] for r in rows}
    assert {"paper cut svc-linear", "paper interp svc-rbf", "paper cut linearsvc", "ours", "extras only"} <= methods
    assert all(r["min"] <= r["avg"] <= r["max"] for r in rows)


def test_bundled_default_models_exist_and_agree():
    models = load_models([DEFAULT_MODELS])
    assert set(models) == {"behavior", "outcome", "kind"}
    assert len({(m.encoder, m.base, m.step) for m in models.values()}) == 1
    assert models["behavior"].tracker is not None and models["outcome"].scorer is not None
    assert np.isfinite(models["outcome"].scorer.threshold)


def _task_edit(field, value):
    def change(meta):
        if field == "step_m":
            meta["step_m"] = value
        else:
            meta["robot_task"][field] = value

    return change


@pytest.mark.parametrize(
    "field, value, says",
    [
        ("step_m", 0.05, "meta.json field 'step_m' is 0.05, expected the robot_task step, 0.001 m"),
        ("step", 0.05, "meta.json field 'step_m' is 0.001, expected the robot_task step, 0.05 m"),
        ("path_m", [float("nan"), 1e400], "robot_task field 'path_m' is [nan, inf]"),
        ("path_m", [0.2, 0.1], "robot_task field 'path_m' is [0.2, 0.1]"),
        ("sample_dt_s", 0, "robot_task field 'sample_dt_s' is 0, expected a positive number of seconds"),
        ("sample_dt_s", -5, "robot_task field 'sample_dt_s' is -5"),
        ("max_speed", 1e308, "robot_task field 'max_speed' is 1e+308, expected 1e-06 to 10000 m/s"),
        ("max_speed", True, "robot_task field 'max_speed' is True"),
        ("follows", {"approach": {"rotation": -5}}, "robot_task field 'follows'"),
        ("follows", {"approach": {"nowhere": 1}}, "robot_task field 'follows' names behaviors that are not in"),
        ("behaviors", ["approach", "approach"], "robot_task field 'behaviors'"),
        ("behaviors", ["approach", "rotation", "insertion", "mating", "wipe"], 'robot_task behaviors ["approach"'),
    ],
)
def test_a_tampered_robot_task_is_refused_naming_the_file_and_the_field(tmp_path, field, value, says):
    """meta.json is outside the estimators' hash: every robot_task field is checked when the model is
    loaded, not trusted (a 0.05 m step_m over a 0.001 m task step encoded 50 times fewer symbols)."""
    path = _rewrite(DEFAULT_MODELS / "behavior.pagmodel", tmp_path / "t.pagmodel", meta_change=_task_edit(field, value))
    with pytest.raises(ModelError) as err:
        load_model(path)
    assert str(err.value).startswith(f"{path}: meta.json") and says in str(err.value), str(err.value)


def test_a_tampered_robot_task_in_the_cli_is_one_line_exit_2(tmp_path, capsys, bundled):
    path = _rewrite(
        DEFAULT_MODELS / "behavior.pagmodel", tmp_path / "t.pagmodel", meta_change=_task_edit("step_m", 0.05)
    )
    assert main(["evaluate", str(bundled[0]), "--model", str(path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(path) in err[0] and "'step_m'" in err[0], err
