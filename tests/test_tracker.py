"""The online behavior tracker on a cyclic task it has never seen: accuracy on held-out runs, the
compiled filter against a plain numpy one, chunking, and models saved before its newer parts."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from pagstream.analyzers.evaluate import evaluate_model, label_runs, online_metrics
from pagstream.analyzers.model_files import load_model, save_model
from pagstream.classifiers import BehaviorTracker, RollingClassifier, window_features
from pagstream.run import behavior_at
from pagstream.task import Task
from pagstream.training import expected_fit_warnings, fit_task

from .tasks import pick_and_place
from .test_stream_checks import CHECK, check_stream, cuts, rolling_case


@pytest.fixture(scope="module")
def cyclic():
    """A behavior model of the 5-phase pick-and-place (a cycle repeated 2-3 times per run) from 6
    runs, as ``train`` makes it, and 6 other runs encoded with its step."""
    runs = pick_and_place(12, 0)
    task = Task.from_runs(runs[:6])
    train = label_runs(runs[:6], "aff", 19, task.step, task.max_speed)
    test = label_runs(runs[6:], "aff", 19, task.step, task.max_speed)
    with expected_fit_warnings():
        model = fit_task(train, "behavior", encoder="AFF", base=19, step=task.step, max_speed=task.max_speed)
    return model, test


def test_the_tracker_follows_a_cyclic_task_on_held_out_runs(cyclic):
    model, test = cyclic
    on = online_metrics({"behavior": model}, test)
    assert on["runs"] == 6 and on["threshold"] is None
    # measured 89.8% (README; 89.2% publishing the likeliest state); 85.1% with the plain HMM, whose
    # window classifier jumped through the cycle in the middle of the long reach and carry arcs
    assert on["frame_accuracy_all"] >= 0.87
    assert model.tracker.boundary_ is not None and model.tracker.emission_power_ in BehaviorTracker.POWERS


def test_the_segment_model_labels_held_out_segments_and_survives_its_model_file(cyclic, tmp_path):
    model, test = cyclic
    res = evaluate_model(model, test)
    # measured 100% (README); the edit-distance 1-NN before it: 90.0% (reach taken for carry, place for lift)
    assert res["n"] == 60 and res["accuracy"] >= 0.95
    assert res["accuracy"] > res["baselines"]["duration_only"] + 0.5
    save_model(model, tmp_path / "b.pagmodel")
    again = load_model(tmp_path / "b.pagmodel")
    assert evaluate_model(again, test)["confusion"] == res["confusion"]


def _reference(tracker: BehaviorTracker, X: np.ndarray) -> np.ndarray:
    """The filter the tracker documents, in plain numpy: emissions (p(state | row) / p(state)) to the
    power ``emission_power_``; each state's chance of leaving times P(start | row) / base rate, at
    most 0.99 (no boundary model: the learned transitions as they are)."""
    cols = tracker.columns_
    p = tracker.clf_.predict_proba(X[:, cols])[:, tracker._cols]
    e = (np.maximum(p, 1e-9) / tracker.prior_) ** getattr(tracker, "emission_power_", 1.0)
    T = tracker.transitions_
    leave = 1.0 - np.diag(T)
    boundary = getattr(tracker, "boundary_", None)
    gain = None if boundary is None else boundary[0].predict_proba(X[:, cols])[:, 1] / boundary[1]
    alpha, out = tracker.start_ * e[0], []
    for k in range(len(X)):
        if k:
            A = T
            if gain is not None:
                scale = np.minimum(gain[k], 0.99 / leave)
                A = T * scale[:, None]
                A[np.diag_indices_from(A)] = 1.0 - leave * scale
            alpha = (alpha @ A) * e[k]
        alpha = alpha / alpha.sum()
        out.append(alpha)
    return np.array(out)


def test_the_compiled_filter_is_the_documented_one_and_old_models_filter_as_before(cyclic):
    model, test = cyclic
    tracker = model.tracker
    g = test[0].grammar
    X = window_features(g.symbol, g.time, tracker.base, tracker.window_size)
    got = tracker.posteriors(X)
    assert np.allclose(got, _reference(tracker, X), rtol=0, atol=1e-9)
    # a model saved before the boundary, the power and the window choice: the plain HMM of its window
    old = BehaviorTracker()
    old.__dict__.update({k: v for k, v in tracker.__dict__.items() if not k.startswith("_linear")})
    for name in ("boundary_", "emission_power_", "window_", "seen_"):
        del old.__dict__[name]
    old.__dict__.pop("_successors_cache", None)
    old.window = tracker.window_size
    plain = old.posteriors(X)
    assert np.allclose(plain, _reference(old, X), rtol=0, atol=1e-9) and not np.allclose(plain, got)
    anns = RollingClassifier(old).annotate(g.symbol, g.time)
    assert len(anns) == g.symbol.size + 1
    assert [a.behavior for a in anns[:-1]] == [old.states_[i] for i in plain.argmax(axis=1)]  # published: the likeliest


def test_the_published_behavior_follows_only_learned_transitions_unless_the_filter_left_them(cyclic):
    model, test = cyclic
    tracker = model.tracker
    index = {b: i for i, b in enumerate(tracker.states_)}
    moves = unseen = 0
    for lr in test:
        anns = RollingClassifier.from_models({"behavior": model}).annotate(lr.grammar.symbol, lr.grammar.time)[:-1]
        for a, b in zip(anns, anns[1:], strict=False):
            i, j = index[a.behavior], index[b.behavior]
            if i != j:
                moves += 1
                allowed = np.flatnonzero(tracker.seen_[i])
                if not tracker.seen_[i, j]:
                    unseen += 1
                    assert sum(b.behavior_scores[tracker.states_[s]] for s in allowed) < tracker.HOLD
            assert b.behavior_scores[b.behavior] >= max(
                b.behavior_scores[tracker.states_[s]] for s in np.flatnonzero(tracker.seen_[i])
            )
    assert moves >= 6 * 10 and unseen <= moves // 10  # 2-3 cycles of 5 behaviors per run


@CHECK
@given(symbols=st.lists(st.integers(1, 18), min_size=1, max_size=150), gaps=st.integers(1, 10**9), cuts=cuts)
def test_the_tracker_passes_the_stream_check(cyclic, symbols, gaps, cuts):
    s = np.array(symbols, dtype=np.int64)
    t = np.cumsum(np.full(s.size, gaps, dtype=np.int64))
    check_stream(rolling_case({"behavior": cyclic[0]}), (s, t), s.size, cuts)


def test_a_real_run_pushed_in_chunks_gives_the_batch_annotations_bit_for_bit(cyclic):
    model, test = cyclic
    g = test[1].grammar
    rc = RollingClassifier.from_models({"behavior": model})
    batch = rc.annotate(g.symbol, g.time)
    rng = np.random.default_rng(3)
    bounds = [0, *sorted(rng.choice(np.arange(1, g.symbol.size), 30, replace=False).tolist()), g.symbol.size]
    got = [a for lo, hi in zip(bounds, bounds[1:], strict=False) for a in rc.push(g.symbol[lo:hi], g.time[lo:hi])]
    got += rc.flush()
    assert got == batch
    truth = behavior_at(g.time, test[1].run.transitions)
    assert {a.behavior for a in got[:-1]} == set(truth.tolist()) - {""}  # every phase is seen
