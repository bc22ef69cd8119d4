"""Tasks pagstream has never seen, with their own phase names, counts, rates and scales."""

from __future__ import annotations

import json

import pytest

from .proc import last_json, outputs_by_robot, run
from .tasks import one_phase, pick_and_place, two_phase, write_task


@pytest.fixture(scope="module")
def two(tmp_path_factory):
    root = tmp_path_factory.mktemp("two")
    runs = two_phase(12, 0)
    write_task(runs[:6], root / "train")
    write_task(runs[6:], root / "test")
    r = run("train", str(root / "train"), "--task", "behavior", "-o", str(root / "m" / "behavior.pagmodel"))
    assert r.returncode == 0, r.stderr
    assert "classes push, retract" in r.stdout and "chosen from the recordings" in r.stdout
    return root


def test_a_two_phase_task_trains_and_beats_its_baselines_on_unseen_runs(two):
    r = run("evaluate", str(two / "test"), "--model", str(two / "m"), "--json")
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout)["models"]["behavior"]
    assert res["labels"] == ["push", "retract"]
    assert res["accuracy"] >= 0.9
    assert res["accuracy"] > res["baselines"]["majority"] and res["accuracy"] > res["baselines"]["duration_only"]


def test_a_behavior_model_alone_gives_online_frame_accuracy(two):
    r = run("evaluate", str(two / "test"), "--model", str(two / "m"), "--online", "--json")
    assert r.returncode == 0, r.stderr
    on = json.loads(r.stdout)["online"]
    assert on["threshold"] is None and on["runs"] == 6
    assert 0.5 < on["frame_accuracy_all"] <= 1


def test_analyze_annotates_with_the_tasks_own_names_and_no_internal_error(two, tmp_path):
    out = tmp_path / "out.mcap"
    recs = sorted((two / "test").glob("*.mcap"))[:2]
    r = run("analyze", "--mcap", *map(str, recs), "--model", str(two / "m"), "--record", str(out))
    assert r.returncode == 0, r.stderr
    assert last_json(r.stdout)["stats"]["faults"] == {}
    anns = [a for robot in outputs_by_robot(out).values() for a in robot["annotation"]]
    assert anns and {a["behavior"] for a in anns} <= {"push", "retract"}
    assert all(set(a["behavior_scores"]) == {"push", "retract"} and a["outcome"] == "" for a in anns)


def test_a_one_behavior_task_trains_and_annotates(tmp_path):
    write_task(one_phase(4, 1), tmp_path / "runs")
    r = run("train", str(tmp_path / "runs"), "--task", "behavior", "-o", str(tmp_path / "m" / "behavior.pagmodel"))
    assert r.returncode == 0, r.stderr
    r = run("evaluate", str(tmp_path / "runs"), "--model", str(tmp_path / "m"), "--online", "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["online"]["frame_accuracy_all"] == 1.0


def test_the_bundled_hiro_models_warn_on_a_foreign_task_and_strict_refuses(tmp_path):
    write_task(pick_and_place(2, 3), tmp_path / "runs")
    r = run("review", str(tmp_path / "runs"), "--model", "-o", str(tmp_path / "r.rrd"))
    assert r.returncode == 0, r.stderr
    warned = [ln for ln in r.stderr.splitlines() if "does not fit these recordings" in ln]
    assert any("were never seen in training" in ln for ln in warned), r.stderr
    r = run("review", str(tmp_path / "runs"), "--model", "--strict", "-o", str(tmp_path / "s.rrd"))
    err = [ln for ln in r.stderr.splitlines() if ln.startswith("pagstream: error:")]
    assert r.returncode == 2 and len(err) == 1 and "--strict" in err[0]


def test_the_live_analyzer_warns_once_about_behaviors_the_model_never_saw(tmp_path):
    write_task(pick_and_place(1, 4), tmp_path / "runs")
    r = run("analyze", "--mcap", str(tmp_path / "runs"))
    assert r.returncode == 0, r.stderr
    lines = [ln for ln in r.stderr.splitlines() if "is not one the model knows" in ln]
    assert {ln.split("'")[1] for ln in lines} == {"reach", "grasp", "lift", "carry", "place"}
