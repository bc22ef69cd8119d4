"""Failure kind: signed-axis labels, task-frame features, per-axis classifiers, the online tracker."""

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pagstream import records
from pagstream.dataset import LabelledRun
from pagstream.kind import (
    KindFeatures,
    KindTracker,
    feature_names,
    kind_features,
    kind_label,
    parse_deviation,
    parse_kind,
    signed_axes,
    unit_quaternions,
)
from pagstream.pipeline import RobotPipeline, analyze_run
from pagstream.run import Run, quaternion_from_rpy
from pagstream.training import fit_task

HZ = 200
AXES = {"x": 0, "y": 1}


def _run(
    kind: str, seed: int, *, jump: bool = False, shift=(0.0, 0.0, 0.0), yaw0: float = 0.0, sizes: bool = False
) -> Run:
    """A synthetic insertion: approach 30 mm along -z, contact, then back up 10 mm; a kind's
    deviation moves the part 3-5 mm along its signed axes after contact, and ``r`` turns it
    0.12-0.2 rad about x (``sizes``: kept as the run's ``deviation`` metadata)."""
    rng = np.random.default_rng(seed)
    n1, n2 = 400, 300
    z = np.r_[np.linspace(0.0, -0.03, n1), np.linspace(-0.03, -0.02, n2)]
    xyz = np.c_[np.zeros(n1 + n2), np.zeros(n1 + n2), z] + rng.normal(0, 2e-5, (n1 + n2, 3))
    roll = np.zeros(n1 + n2)
    deviation = ""
    for ax, sign in (parse_kind(kind) or {}).items():
        size = rng.uniform(0.003, 0.005)
        ramp = np.r_[np.zeros(n1), np.linspace(0, 1, n2)] * sign * size
        if ax == "r":
            roll += ramp * 40
        else:
            xyz[:, AXES[ax]] += ramp
        deviation += f"{'+' if sign > 0 else '-'}{ax}{size * (40 if ax == 'r' else 1):.6f}"
    xyz += np.asarray(shift)
    if jump:  # a logger's change of reference: everything after sample 500 is 56 mm off
        xyz[500:, 2] += 0.056
    t = (np.arange(n1 + n2) * 1e9 / HZ).astype(np.int64)
    quat = quaternion_from_rpy(roll, np.zeros_like(roll), np.full_like(roll, yaw0))
    return Run("arm", f"{kind}-{seed}", t, xyz, quat, transitions=[(0, "reach"), (int(t[n1]), "push")],
               outcome="failure", kind=kind, metadata={"deviation": deviation} if sizes else {})  # fmt: skip


def _labelled(runs, step=1e-3):
    return [LabelledRun(r, r.encode(step=step), step) for r in runs]


def test_kinds_are_signed_axis_sets_or_labels():
    assert parse_kind("+x-y+r") == {"x": 1, "y": -1, "r": 1}
    assert parse_kind("none") == {}
    assert parse_kind("jam") is None and parse_kind("+x+x") is None and parse_kind("+x jam") is None
    assert signed_axes(["+r", "+x+r", "-y-r", "+x-y+r", "none"]) == ["x", "y", "r"]
    assert signed_axes(["+x", "jam"]) is None
    assert kind_label({"x": 1, "y": 0, "r": -1}, ["x", "y", "r"]) == "+x-r"
    assert kind_label({}, ["x"]) == "none"
    assert parse_deviation("+x0.0075-y0.0085+r0.1745") == {"x": 0.0075, "y": -0.0085, "r": 0.1745}
    assert parse_deviation("+x") is None and parse_deviation("") is None


def test_features_live_in_the_task_frame_and_bridge_the_logger_jump():
    names = feature_names(True)
    plain = kind_features(*_arrays(_run("+x", 1)), contact_ns=_run("+x", 1).transitions[1][0])
    moved = _run("+x", 1, shift=(0.4, -0.2, 0.9), jump=True)
    other = kind_features(*_arrays(moved), contact_ns=moved.transitions[1][0])
    geo = [i for i, n in enumerate(names) if not n.startswith("wrench")]
    np.testing.assert_allclose(other[geo], plain[geo], atol=2e-4)  # the jump sample's own motion is lost
    assert other[names.index("end_x")] > 0.0025  # the +x deviation, in metres
    assert abs(other[names.index("end_z")] + 0.02) < 1e-3  # 30 mm down, 10 up, the 56 mm jump left out


def test_angles_are_unwrapped_across_pi():
    r = _run("+r", 2, yaw0=np.pi - 0.001)  # yaw starts just below pi: a wrapped yaw would jump 2 pi
    t, xyz, q = _arrays(r)
    spin = quaternion_from_rpy(np.zeros(t.size), np.zeros(t.size), np.pi - 0.001 + np.linspace(0, 0.01, t.size))
    f = kind_features(t, xyz, spin, contact_ns=r.transitions[1][0])
    names = feature_names(True)
    assert abs(f[names.index("end_yaw")] - 0.01) < 1e-6
    assert abs(f[names.index("max_yaw")] - 0.01) < 1e-6 and abs(f[names.index("min_yaw")]) < 1e-9


@settings(max_examples=15, deadline=None)
@given(cut=st.integers(1, 699))
def test_bad_orientations_hold_the_last_one_for_any_chunking(cut):
    r = _run("+x-y+r", 3)
    q = r.quat.copy()
    q[5], q[300], q[301], q[600] = (0, 0, 0, 0), (np.nan,) * 4, (1e300, 1e300, 0, 0), (np.inf, 0, 0, 1)
    with np.errstate(all="raise"):
        whole = KindFeatures()
        whole.push(r.t, r.xyz, q)
        parts = KindFeatures()
        parts.push(r.t[:cut], r.xyz[:cut], q[:cut])
        parts.push(r.t[cut:], r.xyz[cut:], q[cut:])
    clean = KindFeatures()
    clean.push(r.t, r.xyz, r.quat)
    assert np.array_equal(np.isnan(whole.features()), np.isnan(clean.features()))  # NaN only where a clean run has it
    assert np.array_equal(whole.features(), parts.features(), equal_nan=True)
    u = unit_quaternions(q)
    assert np.array_equal(u[5], u[4]) and np.array_equal(u[300], u[299]) and np.array_equal(u[600], u[599])
    assert np.allclose(u[301], [2**-0.5, 2**-0.5, 0, 0])


def _arrays(r):
    return r.t, r.xyz, r.quat


@settings(max_examples=25, deadline=None)
@given(cuts=st.lists(st.integers(1, 699), max_size=8), contact=st.integers(0, 699), wsplit=st.integers(0, 50))
def test_any_chunking_gives_the_batch_features(cuts, contact, wsplit):
    r = _run("+x-y+r", 3, jump=True)
    w = np.random.default_rng(0).normal(size=(50, 6))
    wt = np.arange(50) * 10**8
    batch = kind_features(r.t, r.xyz, r.quat, contact_ns=int(r.t[contact]), wrench_t=wt, wrench=w,
                          symbols=np.arange(1, 19))  # fmt: skip
    f = KindFeatures()
    edges = sorted({0, contact + 1, r.t.size, *cuts})
    for a, b in zip(edges[:-1], edges[1:], strict=True):
        f.push(r.t[a:b], r.xyz[a:b], r.quat[a:b])
        if b == contact + 1:
            f.contact()
    f.push_wrench(wt[:wsplit], w[:wsplit])
    f.push_wrench(wt[wsplit:], w[wsplit:])
    f.push_symbols(np.arange(1, 10))
    f.push_symbols(np.arange(10, 19))
    assert np.array_equal(f.features(), batch, equal_nan=True)


@pytest.fixture(scope="module")
def synthetic():
    kinds = ["+x", "-x", "+y", "-y", "none", "+r", "+x+r", "-y+r"]
    train = _labelled([_run(k, s) for k in kinds for s in range(4)])
    test = _labelled([_run(k, 100 + s) for k in kinds + ["+x-y", "-x+y+r"] for s in range(2)])
    return train, test


@pytest.fixture(scope="module")
def models(synthetic):
    """The behavior and kind models of the synthetic training runs, fitted once for the module."""
    train, _ = synthetic
    return {t: fit_task(train, t, encoder="AFF", base=19, step=1e-3) for t in ("behavior", "kind")}


def test_per_axis_model_answers_kinds_it_never_saw(synthetic, models):
    _, test = synthetic
    model = models["kind"]
    assert model.estimator.axes_ == ["x", "y", "r"]
    X = np.array([kind_features(lr.run.t, lr.run.xyz, lr.run.quat, contact_ns=lr.run.transitions[1][0],
                                symbols=lr.grammar.symbol, max_speed=model.kind_settings.max_speed)
                  for lr in test])  # fmt: skip
    pred = model.estimator.predict(X)
    truth = [lr.run.kind for lr in test]
    assert np.mean(pred == np.array(truth)) >= 0.9
    unseen = [p for p, t in zip(pred, truth, strict=True) if t in ("+x-y", "-x+y+r")]
    assert unseen.count("+x-y") + unseen.count("-x+y+r") >= 3  # composed from the axes
    scores = model.estimator.axis_scores(X[:1])
    assert scores.shape == (1, 3) and np.all(np.abs(scores) <= 1)


def test_labels_that_are_not_axes_get_one_multiclass_model(synthetic):
    train, _ = synthetic
    names = {"+x": "jam", "-x": "slip", "none": "ok"}
    runs = [lr for lr in train if lr.run.kind in names]
    for lr in runs:
        lr.run.kind = names[lr.run.kind]
    try:
        model = fit_task(runs, "kind", encoder="AFF", base=19, step=1e-3)
    finally:
        inverse = {v: k for k, v in names.items()}
        for lr in runs:
            lr.run.kind = inverse[lr.run.kind]
    assert model.estimator.axes_ == [] and sorted(model.classes) == ["jam", "ok", "slip"]


def test_model_file_round_trip_and_refuses_bad_settings(synthetic, tmp_path):
    import zipfile

    from pagstream.analyzers.model_files import load_model, save_model
    from pagstream.errors import ModelError

    train, test = synthetic
    model = fit_task(train, "kind", encoder="AFF", base=19, step=1e-3)
    X = np.array([kind_features(lr.run.t, lr.run.xyz, lr.run.quat, symbols=lr.grammar.symbol) for lr in test])
    before = model.estimator.predict(X)
    model.estimator._axis_proba_row(X[0])  # a used model (its caches made) saves as a fresh one
    path = tmp_path / "kind.pagmodel"
    save_model(model, path)
    back = load_model(path)
    assert back.kind_settings == model.kind_settings
    assert np.array_equal(back.estimator.predict(X), before)
    with zipfile.ZipFile(path) as z:
        meta, blob = json.loads(z.read("meta.json")), z.read("estimators.skops")
    meta["kind_settings"]["base"] = 20
    bad = tmp_path / "bad.pagmodel"
    with zipfile.ZipFile(bad, "w") as z:
        z.writestr("meta.json", json.dumps(meta))
        z.writestr("estimators.skops", blob)
    with pytest.raises(ModelError, match="kind_settings"):
        load_model(bad)


def _pipeline(models, tracker_every=1.0):
    from pagstream.classifiers import RollingClassifier

    return RobotPipeline(
        "aff", 19, 1e-3, classifier=RollingClassifier.from_models(models),
        kind=KindTracker.from_models(models, every_s=tracker_every),
    )  # fmt: skip


def test_online_kind_from_first_contact_on_and_any_chunking(models, synthetic):
    from pagstream.records import PoseBatch

    _, test = synthetic
    run = next(lr.run for lr in test if lr.run.kind == "+x+r")
    whole = analyze_run(run, _pipeline(models))
    anns = whole.annotations
    first = next(i for i, a in enumerate(anns) if a.kind)
    assert all(not a.kind for a in anns[:first]) and all(a.kind for a in anns[first:])
    assert anns[first].behavior != anns[0].behavior  # published from the tracker's first contact
    assert set(anns[first].kind_scores) == {"x", "y", "r"}
    assert whole.final.kind == "+x+r" and whole.final.kind_scores["x"] > 0.5
    pipe, events = _pipeline(models), []
    rng = np.random.default_rng(1)
    cuts = np.r_[0, np.sort(rng.choice(np.arange(1, run.t.size), 40, replace=False)), run.t.size]
    for a, b in zip(cuts[:-1], cuts[1:], strict=True):
        events += pipe.push(PoseBatch(run.t[a:b], run.xyz[a:b], run.quat[a:b], run.frame_id))
    events += pipe.flush()
    anns2 = [e.record for e in events if type(e.record) is records.Annotation]
    assert anns2 == [*anns, whole.final]


def test_a_robot_at_rest_holds_a_bounded_queue_and_the_same_kinds(models, synthetic):
    """Poses that complete no symbol (a robot standing still, streaming) are integrated once
    MAX_POSES_QUEUED wait, not kept until the next symbol: the queue stays bounded and the
    annotations are those of the whole run at once."""
    import dataclasses

    from pagstream.kind import MAX_POSES_QUEUED
    from pagstream.records import POSE_ROW, Pose

    _, test = synthetic
    run = next(lr.run for lr in test if lr.run.kind == "+x+r")
    k, rest = run.t.size // 2, 3000
    dt = int(np.median(np.diff(run.t)))
    t = np.r_[run.t[:k], run.t[k - 1] + dt * np.arange(1, rest + 1), run.t[k:] + dt * rest]
    idx = np.r_[np.arange(k), np.full(rest, k - 1), np.arange(k, run.t.size)]
    still = dataclasses.replace(run, t=t, xyz=run.xyz[idx], quat=run.quat[idx])
    whole = analyze_run(still, _pipeline(models))
    pipe, events, most = _pipeline(models), [], 0
    for i in range(t.size):
        events += pipe.push_one(Pose(int(t[i]), tuple(still.xyz[i].tolist()), tuple(still.quat[i].tolist()), "w"))
        most = max(most, len(pipe.kind._queue))
    events += pipe.flush()
    assert most <= MAX_POSES_QUEUED * POSE_ROW.size  # it held all 3000 before
    anns = [e.record for e in events if type(e.record) is records.Annotation]
    assert anns == [*whole.annotations, whole.final] and whole.final.kind


def test_poses_without_a_usable_orientation_are_kept_counted_and_hold_the_one_before(models, synthetic):
    """An all-zero quaternion (a driver's "unknown") or a NaN one: the pose and its position are kept,
    the kind features hold the orientation before it, and the run's end counts them."""
    from dataclasses import replace

    _, test = synthetic
    run = next(lr.run for lr in test if lr.run.kind == "+x+r")
    quat, held = run.quat.copy(), run.quat.copy()
    quat[100:150], held[100:150] = 0.0, run.quat[99]
    quat[200, 2], held[200] = np.nan, run.quat[199]
    pipe = _pipeline(models)
    bad = analyze_run(replace(run, quat=quat), pipe)
    ref = analyze_run(replace(run, quat=held), _pipeline(models))
    assert bad.faults == {**ref.faults, "orientation": 51} and "orientation" not in ref.faults
    assert bad.sample.size == ref.sample.size == run.t.size  # nothing refused
    assert bad.annotations == ref.annotations and bad.final == ref.final
    assert pipe.stats()["orientations_held"] == 51


def test_annotation_json_keeps_old_fields_and_adds_the_kind():
    old = records.Annotation(5, "approach", {"approach": 1.0}, "success", 0.1)
    assert "kind" not in old.to_json()
    assert records.Annotation.from_json(old.to_json()) == old
    new = records.Annotation(
        5, "rotation", {"rotation": 1.0}, "failure", 0.9, False, kind="+x-r", kind_scores={"x": 0.8, "r": -0.6}
    )
    data = json.loads(json.dumps(new.to_json()))
    assert data["kind"] == "+x-r" and data["kind_scores"] == {"x": 0.8, "r": -0.6}
    assert records.Annotation.from_json(data) == new
    with pytest.raises(records.DecodeError):
        records.Annotation.from_json({**data, "kind_scores": {"x": "high"}})


def test_rerun_carries_kind_predicted_and_axis_scores(models, synthetic, tmp_path):
    from .rrd import file_sink, rows, store

    _, test = synthetic
    run = next(lr.run for lr in test if lr.run.kind == "-y+r")
    res = analyze_run(run, _pipeline(models))
    out = tmp_path / "kind.rrd"
    sink = file_sink(out, "kind")
    sink.log_run("arm", run, res)
    sink.close()
    s = store(out)
    n_kind = sum(1 for a in res.annotations if a.kind)
    x = rows(s, "/robots/arm/kind/score/x")
    assert x.num_rows == n_kind + 1 and n_kind > 0, "every annotation with a kind, and the final one"
    assert x.column("/robots/arm/kind/score/x:Scalars:scalars").to_pylist()[-1] == [res.final.kind_scores["x"]]
    texts = rows(s, "/robots/arm/kind/predicted").column("/robots/arm/kind/predicted:TextLog:text").to_pylist()
    assert texts[-1][0] == f"final: {res.final.kind}"


def test_evaluate_kind_reports_baselines_axes_and_how_early(synthetic, tmp_path, capsys):
    from sklearn.ensemble import RandomForestClassifier

    from pagstream.analyzers.evaluate import format_kind_report, kind_report

    train, _ = synthetic
    rep = kind_report(train, base=19, max_speed=2.0, repeats=1, estimator=RandomForestClassifier(30, random_state=0))
    text = format_kind_report(rep)
    for what in ("kind model", "without timing", "duration only", "majority", "per-axis sign", "end of segment 1"):
        assert what in text
    kind, majority = rep["methods"]["kind model"], rep["methods"]["majority"]
    assert kind["accuracy"] > majority["accuracy"] + 0.5 and set(kind["axis_accuracy"]) == {"x", "y", "r"}
    assert rep["cut_names"][-1] == "end of segment 1"
    assert rep["cuts"][-1]["accuracy"] < 0.5 < kind["accuracy"]  # the deviation comes after contact here
    assert rep["holdout"]["accuracy"] >= 0.7
    assert rep["label_flags"] == [] and rep["subset"]["accuracy"] == kind["accuracy"]  # clean labels: none flagged
    assert rep["holdout"]["subset"]["accuracy"] == rep["holdout"]["accuracy"]


def test_default_columns_read_the_rotation_vector_not_roll_pitch_yaw():
    from pagstream.kind import default_columns

    names = feature_names(True)
    used = {names[i] for i in default_columns(grammar=False)}
    assert {"contact_rz", "end_rx", "max_ry", "contact_x"} <= used
    assert not any(n.endswith(("_roll", "_pitch", "_yaw")) for n in used)
    assert {"contact_roll", "end_yaw"} <= {names[i] for i in default_columns(grammar=False, euler=True)}


def test_label_check_flags_the_run_whose_motion_says_another_sign(synthetic):
    from pagstream.analyzers.evaluate import kind_label_check
    from pagstream.kind import KindSettings, default_columns, kind_matrix

    train, _ = synthetic
    s = KindSettings(max_speed=2.0)
    X, y, groups = kind_matrix(train, s)
    assert kind_label_check(X, y, default_columns(settings=s)) == []
    wrong = int(np.flatnonzero(y == "+x")[0])
    y[wrong] = "-x"  # the part went +x, the label says -x
    flags = kind_label_check(X, y, default_columns(settings=s))
    assert [(f["row"], f["axis"], f["label"], f["motion"]) for f in flags] == [(wrong, "x", -1, 1)]


def test_deviation_size_beats_the_median_and_one_mislabelled_size_spoils_no_other():
    from pagstream.analyzers.evaluate import kind_magnitudes
    from pagstream.kind import KindSettings, default_columns, kind_matrix

    runs = _labelled([_run(k, s, sizes=True) for k in ("+r", "+x+r", "-y+r") for s in range(5)])
    s = KindSettings(max_speed=2.0)
    X, cols = kind_matrix(runs, s)[0], default_columns(settings=s)
    mag = kind_magnitudes(runs, X, cols, repeats=1)
    assert list(mag) == ["r"] and mag["r"]["n"] == 15  # x and y: too few runs
    assert mag["r"]["beats_median"] and mag["r"]["mae"] < mag["r"]["median_mae"] / 2
    odd = runs[0].run
    odd.metadata["deviation"] = odd.metadata["deviation"].replace("r", "r1")  # 10x or more, as HIRO's +x0.100
    assert kind_magnitudes(runs, X, cols, repeats=1)["r"]["medae"] < mag["r"]["median_medae"] / 2


def test_hiro_import_keeps_the_deviation_for_the_magnitude_figures():
    from pagstream.recorders.hiro import read_trial

    from .conftest import HIRO_FIXTURES

    run, _ = read_trial(HIRO_FIXTURES / "sim_failure" / "XX+r0.4338")
    assert parse_deviation(run.metadata["deviation"]) == {"r": 0.4338}


def test_runs_without_kinds_give_an_empty_matrix():
    from pagstream.kind import KindSettings, kind_matrix

    s = KindSettings()
    X, y, groups = kind_matrix([], s)
    assert X.shape == (0, s.features().width) and y.size == 0 == groups.size


def test_compiled_forest_equals_scikit_learn_and_refuses_corrupt_trees():
    from sklearn.ensemble import RandomForestClassifier

    from pagstream.kind import TreeEnsemble

    rng = np.random.default_rng(0)
    X, y = rng.normal(size=(200, 12)), rng.integers(0, 3, 200)
    X[rng.random(X.shape) < 0.05] = np.nan
    forest = RandomForestClassifier(50, max_features=0.3, random_state=0).fit(X, y)
    trees = TreeEnsemble.from_forest(forest)
    Xt = rng.normal(size=(300, 12))
    Xt[rng.random(Xt.shape) < 0.1] = np.nan
    assert np.array_equal(trees.predict_proba(Xt), forest.predict_proba(Xt))
    with pytest.raises(ValueError, match="inconsistent"):
        trees.predict_proba(Xt[:, :5])  # fewer features than the trees split on
    for corrupt in (10**9, int(trees.roots[0])):  # a child outside the arrays; a cycle back to the root
        bad = TreeEnsemble.from_forest(forest)
        bad.left[bad.left >= 0] = corrupt
        with pytest.raises(ValueError, match="inconsistent"):
            bad.predict_proba(Xt[:1])


def _reference_features(t, xyz, contact: int, w, max_jump: float):
    """A plain numpy reading of the position, path, tail, duration and wrench columns (no speed
    limit: a jump is a step longer than ``max_jump``), to check the compiled kernels against."""
    d = np.diff(xyz, axis=0, prepend=xyz[:1])
    d[np.sqrt((d**2).sum(axis=1)) > max_jump] = 0.0
    rel, s = np.cumsum(d, axis=0), np.cumsum(np.sqrt((d**2).sum(axis=1)))
    k = int(np.flatnonzero(s <= s[-1] - 0.003)[-1]) if s[-1] > 0.003 else 0
    tail = rel[-1] - rel[k]
    wr = w - w[0]
    return {
        "contact_x": rel[contact, 0], "end_y": rel[-1, 1], "between_z": rel[-1, 2] - rel[contact, 2],
        "min_x": min(rel[:, 0].min(), 0.0), "max_z": max(rel[:, 2].max(), 0.0),
        "after_min_y": rel[contact:, 1].min() - rel[contact, 1],
        "after_max_x": rel[contact:, 0].max() - rel[contact, 0],
        "tail_x": tail[0] / np.linalg.norm(tail), "tail_z": tail[2] / np.linalg.norm(tail),
        "path_approach_m": s[contact], "path_m": s[-1], "duration_approach_s": (t[contact] - t[0]) / 1e9,
        "duration_s": (t[-1] - t[0]) / 1e9, "wrench_mean_fx": wr[:, 0].mean(), "wrench_min_mz": wr[:, 5].min(),
        "wrench_end_fy": wr[-1, 1],
    }  # fmt: skip


def test_compiled_features_equal_a_plain_numpy_reading_on_a_dense_walk_with_jumps():
    rng = np.random.default_rng(4)
    n = 3000  # 10 um steps: ~300 poses within the 3 mm tail, more than its first 64 rows
    xyz = np.cumsum(rng.normal(0, 1e-5, (n, 3)) + [4e-6, -2e-6, 1e-6], axis=0)
    xyz[1000:] += [0.0, 0.0, 0.05]  # the logger's change of reference, bridged
    xyz[2200:] -= [0.03, 0.0, 0.0]
    t = np.cumsum(rng.integers(4_000_000, 6_000_000, n)).astype(np.int64)
    w = rng.normal(0, 2, (400, 6))
    f = kind_features(t, xyz, contact_ns=int(t[1500]), wrench_t=np.arange(400), wrench=w, max_speed=None, max_jump=0.01)
    ref = _reference_features(t, xyz, 1500, w, 0.01)
    names = feature_names(True)
    for name, want in ref.items():
        assert f[names.index(name)] == pytest.approx(want, rel=1e-9, abs=1e-12), name


def _tracker_stream(seed: int):
    """A run with wrench samples and annotations (behavior ``b`` from sample 380 on), in time
    order: ("w", i) wrench row i, ("a", k) annotation k; the tracker must have the poses up to an
    annotation's sample before it."""
    r = _run("+x-y+r", seed, jump=True)
    rng = np.random.default_rng(seed)
    w = rng.normal(0, 3, (r.t.size // 2, 6))
    w[[7, 200]] = np.nan  # skipped, for any chunking
    samples = np.sort(rng.choice(np.arange(r.t.size), 90, replace=False))
    anns = [records.Annotation(int(r.t[s]), "a" if s < 380 else "b", {}, "", 0.0) for s in samples]
    items = sorted(
        [(2 * i + 1, 1, ("w", i)) for i in range(len(w))] + [(int(s), 0, ("a", k)) for k, s in enumerate(samples)]
    )
    return r, w, samples, anns, [it[2] for it in items]


def _drive(tracker, seed, pose_cuts, singles, groups):
    """The stream of ``_tracker_stream(seed)`` into ``tracker``: consecutive wrench rows or
    annotations in groups of ``groups`` sizes; poses pushed one by one (``singles``) or in chunks
    ending at ``pose_cuts``, each ahead of the annotation that needs it. Returns the annotations
    and, per evaluation, the feature row it read with the poses, wrench rows and symbols then in."""
    r, w, samples, anns, stream = _tracker_stream(seed)
    symbols = (np.arange(samples.size) % 18 + 1).tolist()
    seen, out, pushed, n_w = [], [], 0, 0
    evaluate = tracker._evaluate

    def recording():
        evaluate()
        f = tracker._feats
        seen.append((f.features(), f.n, n_w, int(f._phases._held[0])))

    tracker._evaluate = recording
    cuts, i, g = sorted({*pose_cuts, r.t.size}), 0, 0
    while i < len(stream):
        part, what = [], stream[i][0]
        while i < len(stream) and len(part) < groups[g % len(groups)] and stream[i][0] == what:
            part.append(stream[i][1])
            i += 1
        g += 1
        if what == "w":
            tracker.push_wrench(None, w[part] if len(part) > 1 else [tuple(w[part[0]].tolist())])
            n_w += len(part)
            continue
        need = int(samples[part[-1]]) + 1
        while pushed < need:
            if singles:
                tracker.push_one(int(r.t[pushed]), tuple(r.xyz[pushed].tolist()), tuple(r.quat[pushed].tolist()))
                pushed += 1
            else:
                end = next(c for c in cuts if c >= need)
                tracker.push(r.t[pushed:end], r.xyz[pushed:end], r.quat[pushed:end])
                pushed = end
        out += tracker.annotate([anns[k] for k in part], samples[part].tolist(), [symbols[k] for k in part])
    tracker.push(r.t[pushed:], r.xyz[pushed:], r.quat[pushed:])
    out.append(tracker.flush(anns[-1]))
    return out, seen


@settings(max_examples=12, deadline=None)
@given(seed=st.integers(0, 2), pose_cuts=st.lists(st.integers(1, 699), max_size=12), singles=st.booleans(),
       groups=st.lists(st.integers(1, 6), min_size=1, max_size=20))  # fmt: skip
def test_tracker_any_chunking_of_poses_wrenches_and_annotations_gives_the_batch_features(
    models, seed, pose_cuts, singles, groups
):
    m, s = models["kind"].estimator, models["kind"].kind_settings
    out, seen = _drive(KindTracker(m, s), seed, pose_cuts, singles, groups)
    one_by_one, _ = _drive(KindTracker(m, s), seed, [], True, [1])
    assert out == one_by_one  # kinds and scores on every annotation, and the final one
    r, w, samples, anns, _ = _tracker_stream(seed)
    contact = int(r.t[samples[[a.behavior for a in anns].index("b")]])
    first = next(k for k, a in enumerate(out) if a.kind)
    assert anns[first].behavior == "b" and all(a.kind for a in out[first:]) and len(seen) >= 3
    symbols = (np.arange(samples.size) % 18 + 1).tolist()
    for row, n, n_w, n_sym in seen:  # each evaluation read the batch features of the run so far
        batch = kind_features(r.t[:n], r.xyz[:n], r.quat[:n], contact_ns=contact, wrench_t=None, wrench=w[:n_w],
                              symbols=symbols[:n_sym], max_speed=s.max_speed, max_jump=s.max_jump,
                              base=s.base, n_phases=s.n_phases)  # fmt: skip
        assert np.array_equal(row, batch, equal_nan=True)
    assert seen[-1][1:] == (r.t.size, len(w), len(symbols))
    p = m.axis_proba(seen[-1][0][None])
    assert out[-1].kind == m.predict_from_axes(p)[0]
    assert out[-1].kind_scores == dict(zip(m.axes_, (p[0, :, 2] - p[0, :, 0]).tolist(), strict=True))


def test_one_row_path_walks_all_axes_in_one_table_with_the_same_bits_and_refuses_corrupt_ones():
    from sklearn.ensemble import RandomForestClassifier

    from pagstream.kind import KindClassifier

    rng = np.random.default_rng(1)
    X = rng.normal(size=(120, 10))
    X[rng.random(X.shape) < 0.05] = np.nan
    y = np.array(["+x-y", "-x", "none", "+x"])[rng.integers(0, 4, 120)]  # no run has +y: y is - or 0
    y[:2] = ["+x-y+r", "-x+r"]  # r: + on two runs only
    model = KindClassifier(RandomForestClassifier(40, random_state=0), columns=[9, 0, 2, 3, 5, 7, 1]).fit(X, y)
    Xt = rng.normal(size=(200, 10)) * 2
    Xt[rng.random(Xt.shape) < 0.1] = np.nan
    for x in Xt:
        assert np.array_equal(model._axis_proba_row(x), model.axis_proba(x[None])[0])
    nodes = model._packed()[1]
    nodes[nodes[:, 1] >= 0, 1] = 10**9  # a child outside the table
    with pytest.raises(ValueError, match="inconsistent"):
        model._axis_proba_row(Xt[0])


def test_a_recorded_pose_with_a_nan_orientation_keeps_its_position(tmp_path):
    """JSON has no NaN: the recording writes that orientation as all zero (none), and the pose stays."""
    from dataclasses import replace

    from pagstream.recorders.mcap_io import write_run
    from pagstream.recorders.sources import read_run

    from .conftest import REAL_SUCCESS

    run = read_run(REAL_SUCCESS)
    quat = run.quat.copy()
    quat[10:21, 0] = np.nan
    write_run(replace(run, quat=quat), tmp_path / "q.mcap")
    back = read_run(tmp_path / "q.mcap")
    assert back.t.size == run.t.size and np.array_equal(back.xyz, run.xyz)
    assert (back.quat[10:21] == 0).all() and np.array_equal(back.quat[21:], run.quat[21:])
