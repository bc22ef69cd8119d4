"""Training copies of a task's runs (``RunAugmenter``): the same copies for a seed, every label
carried by time in its order, and learned from by the behavior tracker only when its held-out check
on the training runs says they help."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from pagstream.analyzers.evaluate import label_runs, online_metrics
from pagstream.classifiers import BehaviorTracker
from pagstream.dataset import LabelledRun
from pagstream.run import behavior_at
from pagstream.task import Task
from pagstream.training import RunAugmenter, _tracker_run, expected_fit_warnings, fit_task

from .tasks import drawers, two_phase, welding


@pytest.fixture(scope="module")
def pushes():
    runs = two_phase(6, 0)
    task = Task.from_runs(runs)
    return task, label_runs(runs, "aff", 19, task.step, task.max_speed)


def test_copies_are_the_same_for_a_seed_and_keep_every_label_in_order(pushes):
    task, runs = pushes
    aug = RunAugmenter(n_copies=2, few_runs=0)
    copies = aug.transform(runs, "AFF", 19, task.max_speed)
    again = RunAugmenter(n_copies=2, few_runs=0).transform(runs, "AFF", 19, task.max_speed)
    other = RunAugmenter(n_copies=2, few_runs=0, random_state=1).transform(runs, "AFF", 19, task.max_speed)
    assert [i for i, _ in copies] == [0, 0, 1, 1, 2, 2, 3, 3, 4, 4, 5, 5]
    for (i, c), (_, d), (_, e) in zip(copies, again, other, strict=True):
        assert (c.run.t == d.run.t).all() and (c.run.xyz == d.run.xyz).all()
        assert (c.grammar.symbol == d.grammar.symbol).all()
        assert not (c.run.t == e.run.t).all()
        src = runs[i].run
        assert [b for _, b in c.run.transitions] == [b for _, b in src.transitions]
        # every sample keeps its behavior: labels are carried by time
        assert (behavior_at(c.run.t, c.run.transitions) == behavior_at(src.t, src.transitions)).all()
        assert (np.diff(c.run.t) > 0).all()
        ratio = c.run.duration_s / src.duration_s
        assert 1 / 1.33 - 1e-6 <= ratio <= 1 / 0.75 + 1e-6
        d_src, d_copy = src.xyz - src.xyz[0], c.run.xyz - c.run.xyz[0]
        scale = np.linalg.norm(d_copy, axis=1).max() / np.linalg.norm(d_src, axis=1).max()
        assert 0.85 <= scale <= 1.15 and np.allclose(d_copy, scale * d_src)
        assert c.grammar.symbol.size and c.step == runs[i].step


def test_a_copy_neither_warped_nor_scaled_is_the_run_itself(pushes):
    task, runs = pushes
    same = RunAugmenter(n_copies=1, few_runs=0, speed=(1.0, 1.0), scale=(1.0, 1.0)).transform(
        runs, "AFF", 19, task.max_speed
    )
    for (_, c), lr in zip(same, runs, strict=True):
        assert (c.grammar.symbol == lr.grammar.symbol).all() and (c.grammar.time == lr.grammar.time).all()


def test_a_run_starting_with_a_nonfinite_sample_is_scaled_about_its_first_finite_one(pushes):
    task, runs = pushes
    src = runs[0].run
    xyz = src.xyz.copy()
    xyz[0] = np.nan
    bad = LabelledRun(dataclasses.replace(src, xyz=xyz), runs[0].grammar, runs[0].step)
    aug = RunAugmenter(n_copies=1, few_runs=0)
    (_, c), (_, ok) = (
        aug.transform([bad], "AFF", 19, task.max_speed)[0],
        aug.transform(runs[:1], "AFF", 19, task.max_speed)[0],
    )
    assert np.isnan(c.run.xyz[0]).all() and np.isfinite(c.run.xyz[1:]).all()
    assert c.grammar.symbol.size > 0.9 * ok.grammar.symbol.size


def test_a_run_stamped_near_the_end_of_int64_gets_no_copy_with_a_wrapped_clock(pushes):
    task, runs = pushes
    src = runs[0].run
    t = src.t.copy()
    t[-1] = 9_000_000_000_000_000_000  # ~230 years after the others: slowed down, it would pass 2**63 ns
    late = LabelledRun(dataclasses.replace(src, t=t), runs[0].grammar, runs[0].step)
    copies = RunAugmenter(n_copies=8, few_runs=0).transform([late], "AFF", 19, task.max_speed)
    assert 0 < len(copies) < 8, "the copies that fit are made, the others are not"
    for _, c in copies:
        assert (np.diff(c.run.t) > 0).all(), "no copy wraps past 2**63 ns into negative times"


def test_copies_with_wrong_labels_are_not_learned_from(pushes):
    task, runs = pushes
    seqs, labels = zip(*[_tracker_run(lr) for lr in runs], strict=True)
    swap = {"push": "retract", "retract": "push", "": ""}
    bad = [(i, (seq, np.array([swap[b] for b in lab]))) for i, (seq, lab) in enumerate(zip(seqs, labels, strict=True))]
    with expected_fit_warnings():
        t = BehaviorTracker(step=task.step, max_speed=task.max_speed).fit(seqs, labels, copies=bad)
    assert t.augmented_ == 0


def _six_and_six(runs, step: float):
    """The first 6 runs labelled to train on, the other 6 to test, and ``fit_task``'s encoding, at
    ``step`` (m: the step 30 symbols a segment give, at which the copies were measured)."""
    task = Task.from_runs(runs[:6], step=step)
    train, test = (label_runs(r, "aff", 19, task.step, task.max_speed) for r in (runs[:6], runs[6:]))
    return train, test, dict(encoder="AFF", base=19, step=task.step, max_speed=task.max_speed)


def test_copies_help_a_task_whose_held_out_runs_differ_in_speed_and_scale():
    train, test, kw = _six_and_six(welding(12, 0), 0.002)
    with expected_fit_warnings():
        plain = fit_task(train, "behavior", augmenter=None, **kw)
        more = fit_task(train, "behavior", **kw)
    assert plain.tracker.augmented_ == 0 and more.tracker.augmented_ == 4
    assert "copies 4" in more.params["tracker"] and more.params["copies"] == 4 and "copies" not in plain.params
    before = online_metrics({"behavior": plain}, test)["frame_accuracy_all"]
    after = online_metrics({"behavior": more}, test)["frame_accuracy_all"]
    # measured 80.7% -> 85.7% (docs/any-task.md)
    assert after >= before + 0.03


def test_eight_copies_help_a_small_training_set_where_four_did_not():
    """The drawers (dwells of random length) on 6 training runs: 4 copies per run did not pass the
    tracker's held-out check on seed 0, 8 do (offered below ``few_runs`` runs) and track the
    held-out runs better; the segment model learns from the first 4 either way."""
    train, test, kw = _six_and_six(drawers(12, 0), 0.005)
    with expected_fit_warnings():
        four = fit_task(train, "behavior", augmenter=RunAugmenter(few_runs=6), **kw)
        eight = fit_task(train, "behavior", **kw)
    assert four.tracker.augmented_ == 0 and eight.tracker.augmented_ == 8
    assert "copies 8" in eight.params["tracker"] and eight.params["copies"] == 4
    before = online_metrics({"behavior": four}, test)["frame_accuracy_all"]
    after = online_metrics({"behavior": eight}, test)["frame_accuracy_all"]
    # measured 85.7% -> 89.6% (docs/any-task.md)
    assert after >= before + 0.025


def test_eight_copies_are_offered_only_to_few_runs(pushes):
    task, runs = pushes
    counts = [len(RunAugmenter(few_runs=n).transform(runs, "AFF", 19, task.max_speed)) / len(runs) for n in (6, 7)]
    assert counts == [4, 8]
