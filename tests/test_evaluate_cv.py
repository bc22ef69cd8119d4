"""``evaluate``'s cross-validated online figures and its encoding line on a task that is not HIRO:
folds whose training runs have one outcome, the step and jump speed chosen as ``train`` chooses
them, samples refused under the names ``review`` gives them, steps readable at every scale."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from sklearn.model_selection import KFold

from pagstream.analyzers.evaluate import encoding_summary, format_encoding_summary, format_online, label_runs
from pagstream.options import step_text
from pagstream.pipeline import RobotPipeline, analyze_run
from pagstream.task import Task

from .conftest import REAL_SUCCESS, RECORDINGS
from .proc import call
from .tasks import two_phase, write_task


@pytest.fixture(scope="module")
def pushes(tmp_path_factory):
    """Six push/retract runs (the data choose a 2 mm step on 3 training runs), run 1 failed: held out in fold 1 of
    ``KFold(2, shuffle=True, random_state=0)``, whose training runs (0, 3, 4) are all successes."""
    runs = two_phase(6, 0)
    runs[1] = dataclasses.replace(runs[1], outcome="failure")
    root = tmp_path_factory.mktemp("pushes")
    write_task(runs, root / "all")
    write_task([runs[i] for i in (0, 2, 3, 4)], root / "ok")
    return root, runs


@pytest.fixture(scope="module")
def pushes_cv(pushes) -> dict:
    """``evaluate all/ --online --cv 2 --json`` once (what it prints is ``format_encoding_summary``
    and ``format_online`` of this)."""
    root, _ = pushes
    r = call("evaluate", str(root / "all"), "--online", "--cv", "2", "--json")
    assert r.returncode == 0, r.stderr  # was: task outcome: the training runs have only one class (success)
    return json.loads(r.stdout)


def test_online_cv_skips_the_outcome_model_in_a_fold_with_one_outcome_and_says_so(pushes, pushes_cv):
    _, runs = pushes
    cv = pushes_cv["online_cv"]
    assert cv["runs"] == 6 and cv["frame_accuracy_all"] is not None  # behavior cross-validated in both folds
    assert cv["folds_without_outcome"] == 1
    scored = [row for row in cv["per_run"] if row["threshold"] is not None]
    assert sorted(row["run"] for row in scored) == [runs[i].run_id for i in (0, 3, 4)]  # fold 2's held-out runs
    assert cv["outcome_runs"] == 3
    assert cv["final_outcome_accuracy"] == np.mean([row["final"] == row["outcome"] for row in scored])
    text = format_online(cv)
    assert "no outcome model in 1 of the 2 folds" in text and "over the other folds' 3 held-out runs" in text


def test_online_cv_chooses_each_fold_s_step_and_jump_speed_from_its_training_runs_as_train_does(pushes, pushes_cv):
    _, runs = pushes
    folds = KFold(2, shuffle=True, random_state=0).split(np.arange(6))
    chosen = [Task.from_runs([runs[i] for i in tr]) for tr, _ in folds]
    assert {t.step for t in chosen} == {0.002}  # not the 1 mm default
    cv = pushes_cv["online_cv"]
    assert cv["fold_encodings"] == [{"step_m": t.step, "max_speed_m_s": t.max_speed} for t in chosen]
    line = format_encoding_summary(pushes_cv["encoding"])
    speeds = " / ".join(f"{t.max_speed:g} m/s" for t in chosen)
    assert f"encoding: 6 runs, step 2 mm in every fold, jumps above {speeds} by fold" in line, line
    assert "(step and jump speed chosen from each fold's training runs, as train does)" in line, line


def test_online_cv_with_one_outcome_in_every_run_and_a_given_step_gives_no_outcome_figure(pushes):
    root, _ = pushes
    r = call("evaluate", str(root / "ok"), "--online", "--cv", "2", "--step", "0.002", "--max-speed", "3", "--json")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    cv = out["online_cv"]
    assert cv["folds_without_outcome"] == 2 and cv["outcome_runs"] == 0
    assert cv["final_outcome_accuracy"] is None and cv["threshold"] is None and cv["frame_accuracy_all"] is not None
    assert cv["fold_encodings"] == [{"step_m": 0.002, "max_speed_m_s": 3.0}] * 2
    assert "no outcome model in any of the 2 folds" in format_online(cv) and "no outcome figures" in format_online(cv)
    line = format_encoding_summary(out["encoding"])
    assert "step 2 mm in every fold, jumps above 3 m/s in every fold (step and jump speed given)" in line, line


def _faulty(run, seed: int = 0):
    """The run with repeated stamps, earlier stamps, NaN and out-of-range positions mixed in."""
    rng = np.random.default_rng(seed)
    t, xyz = run.t.copy(), run.xyz.copy()
    i = rng.choice(np.arange(1, t.size), 40, replace=False)
    t[i[:15]] = t[i[:15] - 1]  # duplicate
    t[i[15:25]] = t[i[15:25] - 1] - 3_000_000  # backwards
    xyz[i[25:32]] = np.nan
    xyz[i[32:]] = 2e5  # beyond the 100 km workspace bound
    return dataclasses.replace(run, t=t, xyz=xyz)


def test_evaluate_names_refused_samples_as_the_pipeline_and_review_do():
    from pagstream.recorders.sources import read_run

    run = _faulty(read_run(REAL_SUCCESS))
    faults = label_runs([run])[0].faults
    pipe = analyze_run(run, RobotPipeline("aff", 19, 0.001, max_speed=2.0)).faults
    assert faults["duplicate"] > 0 and faults["backwards"] > 0 and faults["out_of_range"] > 0
    assert faults == {("jumps" if k == "jump" else k): v for k, v in pipe.items()}
    line = format_encoding_summary(encoding_summary([faults], 0.001, 2.0))
    assert f"{faults['duplicate']} sample(s) refused (duplicate)" in line
    assert f"{faults['backwards']} sample(s) refused (backwards)" in line


def test_evaluate_with_a_model_says_duplicate_stamps_are_duplicates(tmp_path):
    from pagstream.recorders.mcap_io import write_run
    from pagstream.recorders.sources import read_run

    run = read_run(REAL_SUCCESS)
    idx = np.sort(np.r_[np.arange(run.t.size), [100, 200, 300]])  # three samples sent twice, same stamp
    write_run(dataclasses.replace(run, t=run.t[idx], xyz=run.xyz[idx], quat=run.quat[idx]), tmp_path / "dup.mcap")
    r = call("evaluate", str(tmp_path / "dup.mcap"), "--model", str(RECORDINGS / "models" / "outcome.pagmodel"))
    assert r.returncode == 0, r.stderr
    line = next(ln for ln in r.stdout.splitlines() if ln.startswith("encoding:"))
    assert "3 sample(s) refused (duplicate) in 1 run(s)" in line and "backwards" not in line, line


@pytest.mark.parametrize(
    "metres, text",
    [(5e-7, "0.5 µm"), (5e-5, "50 µm"), (1e-4, "0.1 mm"), (0.001, "1 mm"), (0.0015, "1.5 mm"), (0.5, "500 mm"),
     (1.0, "1 m"), (250.0, "250 m"), (1e3, "1 km"), (1e5, "100 km")],
)  # fmt: skip
def test_a_step_reads_in_the_unit_of_its_scale(metres, text):
    assert step_text(metres) == text
    assert f"step {text}," in format_encoding_summary(encoding_summary([{}], metres, 2.0))


def test_every_encoding_line_prints_a_100_km_step_as_100_km():
    rec = str(REAL_SUCCESS)
    for args in (["encode", rec], ["evaluate", rec, "--model", str(RECORDINGS / "models" / "outcome.pagmodel")]):
        r = call(*args, "--step", "1e5")
        assert r.returncode == 0, r.stderr
        assert "step 100 km" in r.stdout and "e+" not in r.stdout, r.stdout  # was: step 1e+08 mm
