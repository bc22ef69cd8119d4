"""Tasks pagstream has never seen, with their own phase names, counts, rates and scales."""

from __future__ import annotations

import json

import numpy as np
import pytest

from pagstream.recorders.sources import read_run
from pagstream.task import FIT_FACTOR, Task

from .proc import call, last_json, outputs_by_robot, run
from .rrd import ns, rows, store
from .tasks import TASKS, fast_10hz, one_phase, pick_and_place, two_phase, write_task


@pytest.fixture(scope="module")
def two(tmp_path_factory):
    root = tmp_path_factory.mktemp("two")
    runs = two_phase(12, 0)
    write_task(runs[:6], root / "train")
    write_task(runs[6:], root / "test")
    r = call("train", str(root / "train"), "--task", "behavior", "-o", str(root / "m" / "behavior.pagmodel"))
    assert r.returncode == 0, r.stderr
    assert "classes push, retract" in r.stdout and "chosen from the recordings" in r.stdout
    assert "'tracker': 'window " in r.stdout and "boundary on" in r.stdout  # what the tracker chose
    return root


def test_a_two_phase_task_trains_and_beats_its_baselines_on_unseen_runs(two):
    r = call("evaluate", str(two / "test"), "--model", str(two / "m"), "--json")
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout)["models"]["behavior"]
    assert res["labels"] == ["push", "retract"]
    assert res["accuracy"] >= 0.9
    assert res["accuracy"] > res["baselines"]["majority"] and res["accuracy"] > res["baselines"]["duration_only"]


def test_a_behavior_model_alone_gives_online_frame_accuracy(two):
    r = call("evaluate", str(two / "test"), "--model", str(two / "m"), "--online", "--json")
    assert r.returncode == 0, r.stderr
    on = json.loads(r.stdout)["online"]
    assert on["threshold"] is None and on["runs"] == 6
    assert 0.9 <= on["frame_accuracy_all"] <= 1  # measured 92.6% (README); 84.5% before the pace features


def test_analyze_annotates_with_the_tasks_own_names_and_no_internal_error(two, tmp_path):
    out = tmp_path / "out.mcap"
    recs = sorted((two / "test").glob("*.mcap"))[:2]
    r = call("analyze", "--mcap", *map(str, recs), "--model", str(two / "m"), "--record", str(out))
    assert r.returncode == 0, r.stderr
    assert last_json(r.stdout)["stats"]["faults"] == {}
    anns = [a for robot in outputs_by_robot(out).values() for a in robot["annotation"]]
    assert anns and {a["behavior"] for a in anns} <= {"push", "retract"}
    assert all(set(a["behavior_scores"]) == {"push", "retract"} and a["outcome"] == "" for a in anns)


def test_a_one_behavior_task_trains_and_annotates(tmp_path):
    write_task(one_phase(4, 1), tmp_path / "runs")
    r = call("train", str(tmp_path / "runs"), "--task", "behavior", "-o", str(tmp_path / "m" / "behavior.pagmodel"))
    assert r.returncode == 0, r.stderr
    r = call("evaluate", str(tmp_path / "runs"), "--model", str(tmp_path / "m"), "--online", "--json")
    assert r.returncode == 0, r.stderr
    on = json.loads(r.stdout)["online"]
    assert on["frame_accuracy_all"] == 1.0
    assert on["final_outcome_accuracy"] is None, "no outcome model: no outcome figure"
    assert 0 < on["frames_before_first_symbol_share"] < 0.2 and on["start_behaviors"] == ["wipe"]


def test_the_bundled_hiro_models_warn_on_a_foreign_task_and_strict_refuses(tmp_path):
    write_task(pick_and_place(2, 3), tmp_path / "runs")
    r = call("review", str(tmp_path / "runs"), "--model", "-o", str(tmp_path / "r.rrd"))
    assert r.returncode == 0, r.stderr
    warned = [ln for ln in r.stderr.splitlines() if "does not fit these recordings" in ln]
    assert any("were never seen in training" in ln for ln in warned), r.stderr
    r = call("review", str(tmp_path / "runs"), "--model", "--strict", "-o", str(tmp_path / "s.rrd"))
    err = [ln for ln in r.stderr.splitlines() if ln.startswith("pagstream: error:")]
    assert r.returncode == 2 and len(err) == 1 and "--strict" in err[0]


def test_the_live_analyzer_warns_once_about_behaviors_the_model_never_saw(tmp_path):
    write_task(pick_and_place(1, 4), tmp_path / "runs")
    r = call("analyze", "--mcap", str(tmp_path / "runs"))
    assert r.returncode == 0, r.stderr
    lines = [ln for ln in r.stderr.splitlines() if "is not one the model knows" in ln]
    assert {ln.split("'")[1] for ln in lines} == {"reach", "grasp", "lift", "carry", "place"}


def test_review_puts_runs_on_absolute_clocks_on_a_run_time_timeline_from_zero(two, tmp_path):
    out = tmp_path / "two.rrd"
    recs = sorted((two / "test").glob("*.mcap"))[:2]
    r = call("review", *map(str, recs), "--model", str(two / "m"), "-o", str(out))
    assert r.returncode == 0, r.stderr
    s = store(out)
    starts = []
    for rec in recs:
        x = rows(s, f"/robots/{rec.stem}/position/x")
        score = rows(s, f"/robots/{rec.stem}/behavior/score/push")
        t, rt = ns(x), ns(x, "run_time")
        assert rt[0] == 0 and all(b - a == u - v for a, b, v, u in zip(t, t[1:], rt, rt[1:], strict=False))
        assert ns(score, "run_time") == [v - t[0] for v in ns(score)]  # the classifier's rows too
        starts.append(t[0])
    assert abs(starts[0] - starts[1]) > 1e9 and min(starts) > 1.6e18  # absolute clocks, apart


@pytest.mark.parametrize("name", sorted(TASKS))
def test_held_out_runs_of_a_task_fit_a_task_learned_from_its_other_runs(name):
    runs = TASKS[name](8, 5)
    task = Task.from_runs(runs[:4])
    assert all(task.mismatches([r]) == [] for r in runs[4:])  # each run alone, as a live analyzer sees it


def test_a_task_of_another_scale_and_rate_says_both(bundled):
    hiro = Task.from_runs([read_run(p) for p in bundled])  # mm-scale moves at 200 Hz
    runs = fast_10hz(2, 6)
    for r in runs:
        r.transitions = []  # a live stream without behavior labels: only rate and scale can tell
    why = hiro.mismatches(runs)  # metres at 10 Hz: 20x in rate, ~50x in path
    assert len(why) == 2 and "samples come every 100 ms" in why[0] and "runs travel" in why[1], why
    assert FIT_FACTOR == 5.0  # the calibration in pagstream/task.py is for this factor


def test_one_symbol_at_a_time_gives_the_batch_annotations_bit_for_bit(two):
    from pagstream.analyzers.model_files import load_models
    from pagstream.classifiers import RollingClassifier

    models = load_models([two / "m" / "behavior.pagmodel"])
    run_ = read_run(sorted((two / "test").glob("*.mcap"))[0])
    m = models["behavior"]
    g = run_.encode(m.encoder.lower(), m.base, m.step, max_speed=m.robot_task.max_speed)
    rc = RollingClassifier.from_models(models)
    xyz = run_.xyz[g.sample]  # where each symbol completed (the tracker's geometry columns)
    one = [a for s, t, p in zip(g.symbol.tolist(), g.time.tolist(), xyz, strict=True) for a in rc.push(s, t, p)]
    one += rc.flush()
    assert len(one) == g.symbol.size + 1 and one == rc.annotate(g.symbol, g.time, xyz=xyz)
    assert {a.behavior for a in one} == {"push", "retract"}


def test_window_features_are_the_same_bits_for_any_chunking():
    from pagstream.classifiers import WindowFeatures

    rng = np.random.default_rng(7)
    s = rng.integers(0, 19, 300)
    t = np.cumsum(rng.integers(0, 50_000_000, 300)).astype(np.int64) + 1_700_000_000_000_000_000
    whole = WindowFeatures(19, 12).chunk(s, t)
    assert np.isfinite(whole).all() and whole.shape == (300, 4 * 19 + 17)
    for cuts in ([1, 2, 50, 299], sorted(rng.choice(300, 20, replace=False).tolist())):
        wf, parts = WindowFeatures(19, 12), []
        for lo, hi in zip([0, *cuts], [*cuts, 300], strict=True):
            parts.append(wf.chunk(s[lo:hi], t[lo:hi]) if hi - lo > 1 else wf.push(int(s[lo]), int(t[lo])))
        assert np.array_equal(np.concatenate(parts), whole)


def test_the_vertical_share_of_motion_is_the_same_for_any_heading_and_sign():
    from pagstream.classifiers import WindowFeatures

    def last_columns(direction):
        xyz = np.outer(np.arange(1, 13), direction) * 1e-3 + [0.4, -0.2, 0.3]
        rows = WindowFeatures(19, 6, step=1e-3).chunk(np.zeros(12, dtype=np.int64), np.arange(12) * 10**8, xyz)
        return rows[-1, -2:]

    for heading in (0.0, 1.0, 2.5, -2.0):
        level = [np.cos(heading), np.sin(heading), 0.0]
        assert np.allclose(last_columns(level), 0.0)
        climb = [np.cos(heading), np.sin(heading), 1.0]
        assert np.allclose(last_columns(climb), np.sqrt(0.5))
    assert np.allclose(last_columns([0.0, 0.0, -1.0]), 1.0) and np.allclose(last_columns([0.0, 0.0, 1.0]), 1.0)
    assert np.allclose(WindowFeatures(19, 6).chunk(np.zeros(5, dtype=np.int64), np.arange(5))[:, -2:], 0.0)


def test_a_behavior_model_with_the_old_window_features_is_refused_in_one_line(two):
    from pagstream.analyzers.model_files import load_models
    from pagstream.classifiers import RollingClassifier
    from pagstream.errors import ModelError

    models = load_models([two / "m" / "behavior.pagmodel"])
    models["behavior"].tracker.layout_ = 1
    models["behavior"].tracker.__dict__.pop("_linear_cache", None)
    with pytest.raises(ModelError, match="older window features: retrain"):
        RollingClassifier.from_models(models).push(1, 0)


def test_the_paper_protocol_on_a_tiny_foreign_set_gives_its_table_without_library_noise(tmp_path):
    write_task(two_phase(2, 7), tmp_path / "runs")  # 4 segments: some training folds hold one label
    r = run("evaluate", str(tmp_path / "runs"), "--protocol", "paper", "--ks", "2,3", "--repeats", "2")
    assert r.returncode == 0, r.stderr
    assert "Warning" not in r.stderr and "Traceback" not in r.stderr, r.stderr
    rows = [ln.split() for ln in r.stdout.splitlines() if ln.startswith("behavior")]
    assert rows and all(ln[-1].endswith("%") for ln in rows)  # no paper figure beside another task's rows
    chosen = Task.from_runs(two_phase(2, 7))  # what train chooses: the protocol encodes at it, not at 1 mm
    line = next(ln for ln in r.stdout.splitlines() if ln.startswith("encoding:"))
    assert f"encoding: 2 runs, step 2 mm, jumps above {chosen.max_speed:g} m/s" in line and chosen.step == 0.002, line
    assert "(step and jump speed chosen from all the recordings, as train does)" in line, line


def test_a_base_other_than_the_models_is_refused_and_another_step_is_said(two):
    rec = str(sorted((two / "test").glob("*.mcap"))[0])
    r = call("evaluate", rec, "--model", str(two / "m"), "--base", "7")
    err = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(err) == 1 and "--base 7: the models read AFF DCC19 grammars" in err[0], r.stderr
    r = call("evaluate", rec, "--model", str(two / "m"), "--step", "0.5")
    assert r.returncode == 0 and "--step 0.5 m instead of the models' own" in r.stderr, r.stderr
    assert "encoding: 1 runs, step 500 mm" in r.stdout


def test_analyze_checks_the_models_fit_and_strict_refuses_and_a_file_without_poses_is_an_error(tmp_path):
    from pagstream import records as rec
    from pagstream.recorders.mcap_io import McapRecordWriter

    write_task(pick_and_place(1, 4), tmp_path / "runs")
    rec_path = str(next((tmp_path / "runs").glob("*.mcap")))
    r = call("analyze", "--mcap", rec_path, "--model")
    assert r.returncode == 0 and "the behavior model (" in r.stderr and "does not fit these recordings" in r.stderr
    assert "behavior.pagmodel) does not fit" in r.stderr, r.stderr  # the file is named
    r = call("analyze", "--mcap", rec_path, "--model", "--strict")
    err = [ln for ln in r.stderr.splitlines() if ln.startswith("pagstream: error:")]
    assert r.returncode == 2 and len(err) == 1 and "(--strict)" in err[0], r.stderr
    empty = tmp_path / "no-poses.mcap"
    with McapRecordWriter(empty) as w:
        w.write_key(rec.key("arm", "transition"), rec.dumps(rec.Transition(5, "reach").to_json()), 5)
    r = call("analyze", "--mcap", str(empty))  # no models: the check is the one after reading
    assert r.returncode == 2 and "no-poses.mcap: no /pag/<robot>/pose messages" in r.stderr, r.stderr


def test_the_unit_step_follows_the_motion_not_the_sample_rate_times_the_noise():
    from pagstream.run import Run
    from pagstream.task import choose_step

    def runs(hz: float) -> list[Run]:
        rng = np.random.default_rng(1)
        t = np.arange(0, 8.0, 1 / hz)
        s = 0.5 - 0.5 * np.cos(np.pi * t / 8.0)  # one slow sweep of 60 mm and a 12 mm circle
        xyz = np.c_[0.06 * s + 0.012 * np.cos(6 * s), 0.012 * np.sin(6 * s), 0.0 * s]
        xyz += rng.normal(0, 0.0002, xyz.shape)  # 0.2 mm of sensor noise per sample
        trans = [(0, "sweep"), (int(4e9), "finish")]
        return [Run("arm", f"r{i}", (t * 1e9).astype(np.int64) + i, xyz, transitions=trans) for i in range(3)]

    assert choose_step(runs(30)) == choose_step(runs(700)) == 0.0005  # 3 runs: ~80 symbols a segment


def test_few_runs_get_a_finer_step_than_many_runs_of_the_same_motion():
    from pagstream.run import Run
    from pagstream.task import choose_step

    t = np.arange(0, 4.0, 0.01)
    x = 0.06 * t / 4.0  # every run one 60 mm reach
    one = Run("arm", "r", (t * 1e9).astype(np.int64), np.c_[x, 0 * x, 0 * x], transitions=[(0, "reach")])
    assert choose_step([one] * 6) == 0.001  # ~60 symbols: a late label costs fewer frames
    assert choose_step([one] * 24) == 0.002  # 30 symbols, as before


def test_a_clock_that_jumps_across_the_int64_range_still_chooses_a_step():
    from pagstream.run import Run
    from pagstream.task import choose_step

    t = np.array([-9 * 10**18, 0, 10**9, 9 * 10**18], dtype=np.int64)  # ~570 years between samples
    xyz = np.array([[0, 0, 0], [0, 0, 0], [0.01, 0, 0], [0.02, 0, 0.0]])
    assert choose_step([Run("arm", "r", t, xyz, transitions=[(0, "reach")])]) > 0  # was a 1.3 TiB arange
