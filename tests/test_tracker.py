"""The online behavior tracker on a cyclic task it has never seen: accuracy on held-out runs, the
compiled filter against a plain numpy one, the geometry columns against a plain numpy reference,
chunking (with positions, and through the pipeline), and models saved before its newer parts."""

from __future__ import annotations

import copy

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from pagstream.analyzers.evaluate import evaluate_model, label_runs, online_metrics
from pagstream.analyzers.model_files import load_model, save_model
from pagstream.classifiers import BehaviorTracker, PauseRule, RollingClassifier, window_features
from pagstream.encoders import AffEncoder
from pagstream.errors import ModelError
from pagstream.pipeline import RobotPipeline, collect
from pagstream.records import Pose, PoseBatch
from pagstream.run import behavior_at
from pagstream.task import Task
from pagstream.training import expected_fit_warnings, fit_task

from .tasks import _RunBuilder, line, pick_and_place, welding
from .test_stream_checks import CHECK, StreamCase, check_stream, cuts, rolling_case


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
    # measured 95.2% with the training copies (docs/any-task.md), 94.1% with the pause rule, 91.6%
    # without it (the geometry columns), 89.8% without them; 85.1% with the plain HMM, whose window
    # classifier jumped through the cycle in the middle of the long reach and carry arcs
    assert on["frame_accuracy_all"] >= 0.93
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
    assert again.tracker.pause_rule() is not None and (again.tracker.pauses_ == model.tracker.pauses_).all()
    assert again.tracker.pause_theta_ == model.tracker.pause_theta_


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
    X = window_features(g.symbol, g.time, tracker.base, tracker.window_size, test[0].run.xyz[g.sample], tracker.step)
    got = tracker.posteriors(X)
    assert np.allclose(got, _reference(tracker, X), rtol=0, atol=1e-9)
    for power in BehaviorTracker.POWERS:  # every power the choice may make, > 1 too
        other = copy.copy(tracker)
        other.__dict__.pop("_linear_cache", None)
        other.emission_power_ = power
        assert np.allclose(other.posteriors(X), _reference(other, X), rtol=0, atol=1e-9)
    # a model saved before the boundary, the power and the window choice: the plain HMM of its window
    old = BehaviorTracker()
    old.__dict__.update({k: v for k, v in tracker.__dict__.items() if not k.startswith("_linear")})
    for name in ("boundary_", "emission_power_", "window_", "seen_"):
        del old.__dict__[name]
    old.__dict__.pop("_successors_cache", None)
    old.window = tracker.window_size
    plain = old.posteriors(X)
    assert np.allclose(plain, _reference(old, X), rtol=0, atol=1e-9) and not np.allclose(plain, got)
    anns = RollingClassifier(old).annotate(g.symbol, g.time, xyz=test[0].run.xyz[g.sample])
    assert len(anns) == g.symbol.size + 1
    assert [a.behavior for a in anns[:-1]] == [old.states_[i] for i in plain.argmax(axis=1)]  # published: the likeliest


def test_the_published_behavior_follows_only_learned_transitions_unless_the_filter_left_them(cyclic):
    model, test = cyclic
    tracker = model.tracker
    index = {b: i for i, b in enumerate(tracker.states_)}
    moves = unseen = 0
    for lr in test:
        g = lr.grammar
        anns = RollingClassifier.from_models({"behavior": model}).annotate(g.symbol, g.time, xyz=lr.run.xyz[g.sample])
        anns = anns[:-1]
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
    true_moves = sum(len(lr.run.transitions) - 1 for lr in test)  # 2-3 cycles of 5 behaviors per run
    assert moves >= true_moves >= 6 * 9 and unseen <= moves // 10


@CHECK
@given(symbols=st.lists(st.integers(1, 18), min_size=1, max_size=150), gaps=st.integers(1, 10**9), cuts=cuts)
def test_the_tracker_passes_the_stream_check(cyclic, symbols, gaps, cuts):
    s = np.array(symbols, dtype=np.int64)
    t = np.cumsum(np.full(s.size, gaps, dtype=np.int64))
    check_stream(rolling_case({"behavior": cyclic[0]}), (s, t), s.size, cuts)


def test_a_real_run_pushed_in_chunks_gives_the_batch_annotations_bit_for_bit(cyclic):
    model, test = cyclic
    g = test[1].grammar
    xyz = test[1].run.xyz[g.sample]
    rc = RollingClassifier.from_models({"behavior": model})
    batch = rc.annotate(g.symbol, g.time, xyz=xyz)
    rng = np.random.default_rng(3)
    bounds = [0, *sorted(rng.choice(np.arange(1, g.symbol.size), 30, replace=False).tolist()), g.symbol.size]
    got = [
        a
        for lo, hi in zip(bounds, bounds[1:], strict=False)
        for a in rc.push(g.symbol[lo:hi], g.time[lo:hi], xyz[lo:hi])
    ]
    got += rc.flush()
    assert got == batch
    truth = behavior_at(g.time, test[1].run.transitions)
    assert {a.behavior for a in got[:-1]} == set(truth.tolist()) - {""}  # every phase is seen


def _geometry_reference(xyz: np.ndarray, step: float, window: int, t_s=None, max_speed: float = 0.0) -> np.ndarray:
    """The geometry columns as documented, in plain numpy: the position from the first symbol's in
    unit steps (sign * log1p), displacements between consecutive symbols of more than 4 steps plus
    ``max_speed`` (m/s) times the seconds between them left out (a logger jump), then the unit
    direction of the motion over the last window // 3 (at least 2) and the last ``window`` symbols,
    then the absolute of each direction's z (its vertical share)."""
    d = np.diff(xyz, axis=0, prepend=xyz[:1])
    dt = np.zeros(len(xyz)) if t_s is None else np.diff(t_s, prepend=t_s[:1])
    d[np.linalg.norm(d, axis=1) > 4.0 * step + max_speed * dt] = 0.0
    q = np.cumsum(d, axis=0)
    cols = [np.sign(q) * np.log1p(np.abs(q) / step)]
    for k in (max(2, window // 3), window):
        idx = np.maximum(np.arange(len(q)) - k, 0)
        move = q - q[idx]
        norm = np.linalg.norm(move, axis=1, keepdims=True)
        cols.append(np.where(norm / step > 1e-9, move / np.where(norm > 0, norm, 1.0), 0.0))
    return np.hstack([*cols, np.abs(cols[1][:, 2:]), np.abs(cols[2][:, 2:])])


def test_the_geometry_columns_are_the_documented_ones_with_a_logger_jump_bridged():
    step, n = 2e-3, 120
    rng = np.random.default_rng(5)
    down = np.c_[np.zeros(60), np.zeros(60), -np.arange(60) * step]  # a straight descent, then a lift
    xyz = np.r_[down, down[::-1] + [0.0, 3 * step, 0.0]] + [0.4, -0.2, 0.9] + rng.normal(0, 1e-4, (n, 3))
    xyz[80:] += [0.05, 0.0, 0.0]  # the logger jumps 5 cm (25 steps) at symbol 80
    s = rng.integers(0, 19, n)
    X = window_features(s, np.arange(n, dtype=np.int64) * 10**7, 19, 12, xyz, step)
    geo = X[:, 4 * 19 + 6 :]
    assert geo.shape == (n, 11) and np.allclose(geo, _geometry_reference(xyz, step, 12), rtol=0, atol=1e-12)
    assert (geo[20:58, 5] < -0.99).all() and (geo[70:115, 5] > 0.99).all()  # down, then up, in world z
    assert abs(geo[-1, 2]) < np.log1p(4.0)  # back near the start height: the jump added nothing
    assert (window_features(s, np.arange(n) * 10**7, 19, 12)[:, 4 * 19 + 6 :] == 0).all()  # no positions: 0


def test_a_fast_robot_at_10_hz_keeps_its_real_motion_in_the_geometry_and_a_logger_jump_is_bridged():
    """At 10 Hz with a 1 mm step one sample moves 8 unit steps: the geometry bridges a jump between
    symbols by the encoder's own speed rule, so it loses none of that motion (the rule of 4 unit
    steps left out 7 of every 8 mm), while the 0.6 m jump of one sample is still left out."""
    step, speed, n = 1e-3, 2.0, 60
    t = np.arange(n, dtype=np.int64) * 10**8  # 10 Hz
    xyz = np.c_[np.arange(n) * 8e-3, np.zeros(n), np.zeros(n)] + [0.3, 0.1, 0.5]  # 80 mm/s along x
    xyz[40:, 1] += 0.6  # the logger jumps 0.6 m sideways in one sample (6 m/s)
    g = AffEncoder(19, step, max_speed=speed).push(t, xyz)
    assert g.symbol.size > 400
    X = window_features(g.symbol, g.time, 19, 12, xyz[g.sample], step, max_speed=speed)
    geo = X[:, 4 * 19 + 6 :]
    ref = _geometry_reference(xyz[g.sample], step, 12, g.time / 1e9, speed)
    assert np.allclose(geo, ref, rtol=0, atol=1e-12)
    moved = xyz[g.sample[-1]] - xyz[g.sample[0]] - [0.0, 0.6, 0.0]  # the real motion, the jump left out
    # all but the two samples' 16 mm between the symbols around the jump, left out with it
    assert np.allclose(np.expm1(np.abs(geo[-1, :3])) * step, np.abs(moved), atol=16e-3 + step)
    old = window_features(g.symbol, g.time, 19, 12, xyz[g.sample], step)  # the rule of models saved before
    assert np.expm1(old[-1, 4 * 19 + 6]) * step < 0.2 * moved[0]


@CHECK
@given(
    symbols=st.lists(st.integers(1, 18), min_size=1, max_size=150),
    seed=st.integers(0, 2**32 - 1),
    cuts=cuts,
)
def test_the_tracker_with_positions_passes_the_stream_check(cyclic, symbols, seed, cuts):
    s = np.array(symbols, dtype=np.int64)
    t = np.cumsum(np.random.default_rng(seed).integers(1, 10**8, s.size)).astype(np.int64)
    xyz = np.cumsum(np.random.default_rng(seed).normal(0, cyclic[0].step, (s.size, 3)), axis=0)
    xyz[s.size // 2 :] += 0.3  # a jump
    models = {"behavior": cyclic[0]}

    def batch(d):
        out = RollingClassifier.from_models(models).annotate(*d[:2], xyz=d[2])
        return out[:-1], out[-1:]

    case = StreamCase(
        make=lambda: RollingClassifier.from_models(models),
        feed=lambda rc, d: rc.push(*d) if len(d[0]) > 1 else rc.push(int(d[0][0]), int(d[1][0]), d[2][0]),
        end=lambda rc: rc.flush(),
        batch=batch,
        take=lambda d, lo, hi: (d[0][lo:hi], d[1][lo:hi], d[2][lo:hi]),
        norm=list,
    )
    check_stream(case, (s, t, xyz), s.size, cuts)


def test_the_pipeline_gives_the_tracker_where_each_symbol_completed_however_the_poses_come(cyclic):
    model, test = cyclic
    assert "+" in model.tracker.features_  # this task's world-frame motion helps: the geometry is chosen
    run = test[2].run
    g = test[2].grammar
    rc = RollingClassifier.from_models({"behavior": model})
    direct = rc.annotate(g.symbol, g.time, xyz=run.xyz[g.sample])
    assert direct != rc.annotate(g.symbol, g.time)  # the positions matter to this model
    pipe = RobotPipeline(model.encoder.lower(), model.base, model.step, max_speed=model.robot_task.max_speed)
    batch = collect(pipe.push(PoseBatch(run.t, run.xyz)) + pipe.flush())
    assert batch.grammar.symbol.tolist() == g.symbol.tolist()
    plain = RollingClassifier.from_models({"behavior": model})
    plain.pauses = None  # without the pause rule: one annotation per symbol, the classifier's own
    pipe = RobotPipeline(
        model.encoder.lower(), model.base, model.step, max_speed=model.robot_task.max_speed, classifier=plain
    )
    assert collect(pipe.push(PoseBatch(run.t, run.xyz)) + pipe.flush()).annotations == direct[:-1]
    pipe = RobotPipeline(
        model.encoder.lower(), model.base, model.step, max_speed=model.robot_task.max_speed, classifier=rc
    )
    whole = collect(pipe.push(PoseBatch(run.t, run.xyz)) + pipe.flush())
    assert len(whole.annotations) > len(direct) - 1  # the pause rule published between symbols
    at_symbols = set(whole.grammar.time.tolist())
    assert [a for a in whole.annotations if a.t_ns in at_symbols] == direct[:-1]  # and left the symbols' as they were
    rng = np.random.default_rng(1)
    bounds = [0, *sorted(rng.choice(np.arange(1, run.t.size), 40, replace=False).tolist()), run.t.size]
    singly = list(range(run.t.size + 1))  # every pose on its own: the live path's one-pose push
    for defer, edges in ((False, bounds), (True, bounds), (False, singly), (True, singly)):
        pipe = RobotPipeline(
            model.encoder.lower(), model.base, model.step, max_speed=model.robot_task.max_speed, classifier=rc,
            defer_annotations=defer,
        )  # fmt: skip
        events = []
        for lo, hi in zip(edges, edges[1:], strict=False):
            if hi - lo == 1:
                events += pipe.push(Pose(int(run.t[lo]), tuple(run.xyz[lo]), (0.0, 0.0, 0.0, 1.0)))
            else:
                events += pipe.push(PoseBatch(run.t[lo:hi], run.xyz[lo:hi]))
        res = collect(events + pipe.flush())
        assert res.annotations == whole.annotations, (defer, len(edges))


def test_a_behavior_model_of_the_older_feature_layout_is_refused_when_loaded_in_one_line(cyclic, tmp_path):
    save_model(cyclic[0], tmp_path / "new.pagmodel")
    old = load_model(tmp_path / "new.pagmodel")
    old.tracker.layout_ = BehaviorTracker.LAYOUT - 1  # as saved before the geometry columns
    old.tracker.__dict__.pop("_linear_cache", None)
    save_model(old, tmp_path / "old.pagmodel")
    with pytest.raises(ModelError, match=r"old\.pagmodel: .*older window features: retrain it") as err:
        load_model(tmp_path / "old.pagmodel")
    assert "\n" not in str(err.value)


def test_a_position_that_is_not_a_finite_number_is_refused_and_the_run_goes_on(cyclic):
    """One NaN or inf position would poison the geometry state for the rest of the run: a one-line
    ``EncodingError``, one symbol or a chunk, and the next good symbols annotate as without it."""
    from pagstream.errors import EncodingError

    model = cyclic[0]
    rc, ref = RollingClassifier(tracker=model.tracker), RollingClassifier(tracker=model.tracker)
    good = [(3, 10, (0.1, 0.2, 0.3)), (4, 20, (0.11, 0.2, 0.3)), (5, 30, (0.12, 0.2, 0.3))]
    for bad in ((float("nan"), 0.0, 0.0), (0.0, float("inf"), 0.0)):
        with pytest.raises(EncodingError, match="finite numbers of metres"):
            rc.push(3, 5, bad)
        with pytest.raises(EncodingError, match="finite numbers of metres"):
            rc.push(np.array([3, 4]), np.array([5, 6]), np.array([bad, bad]))
    assert [rc.push(*g)[0] for g in good] == [ref.push(*g)[0] for g in good]
    assert rc.flush(40) == ref.flush(40)


def _stop_and_go(dwell_in: str, seed: int) -> list:
    """``go`` (a 5 cm move) and ``turn`` (a 5 cm move across), alternating 3 times, each from rest,
    with a 0.3-0.6 s dwell before every ``turn`` that belongs to ``dwell_in`` (``go`` or ``turn``);
    ``go`` follows ``turn`` at once (the pause is its start: published there)."""
    runs = []
    for i in range(4):
        rng = np.random.default_rng([seed, i])
        b = _RunBuilder(rng, [0.4, 0.0, 0.1], 100.0)
        for _ in range(3):
            b.phase("go").travel(line([0.05, 0, 0]), 0.05)
            if dwell_in == "turn":
                b.phase("turn")
            b.dwell(rng.uniform(0.3, 0.6))
            if dwell_in == "go":
                b.phase("turn")
            b.travel(line([0, 0.05, 0]), 0.05)
        runs.append(b.run(robot="r", run_id=f"sg{i}", source="s", frame_id="w", tracking_m=1e-4, metadata={}))
    return runs


@pytest.mark.parametrize("dwell_in", ["go", "turn"])
def test_the_pause_rule_publishes_the_next_behavior_where_training_runs_show_it_starts(dwell_in):
    """A dwell that ends ``go`` keeps ``go`` and publishes ``turn`` when the robot starts to move (its
    onset); a dwell labelled ``turn`` publishes ``turn`` as soon as it is a pause. Learned from the
    training poses alone (seconds per symbol, unit steps), never from the names or the order."""
    runs = _stop_and_go(dwell_in, 3)
    step = 0.002
    labelled = label_runs(runs, "aff", 19, step)
    rows = []
    for lr in labelled:
        g = lr.grammar
        rows.append(
            (
                lr.run.t,
                lr.run.xyz,
                g.sample,
                behavior_at(lr.run.t, lr.run.transitions),
                behavior_at(g.time, lr.run.transitions),
            )
        )
    rule = PauseRule(step).fit(rows, ["go", "turn"])
    go, turn = 0, 1  # the dwell is go's: publish turn at its onset; turn's: at the pause already
    assert (rule.pause_[go], rule.onset_[go]) == ((-1, turn) if dwell_in == "go" else (turn, turn))
    assert 0 < rule.theta_ <= 0.4 and (rule.tau_ns_ > 0).all()


def test_a_live_analyzer_sends_the_pause_rules_behavior_before_the_next_symbol(cyclic):
    """Live annotations wait for the intake to be idle (or the next tick), not for the next symbol: a
    behavior the pause rule publishes during a pause goes out before any later symbol."""
    import json

    from pagstream import records as rec
    from pagstream.analyzers.live import Analyzer

    model, test = cyclic
    run = test[2].run
    outs: list[tuple[str, dict]] = []
    an = Analyzer(
        step=model.step, max_speed=model.robot_task.max_speed, models={"behavior": model},
        emit=lambda r, s, d, lt, att: outs.append((s, json.loads(d))), defer_annotations=True,
    )  # fmt: skip
    for t, p in zip(run.t.tolist(), run.xyz.tolist(), strict=True):
        an.handle("pag/r/pose", rec.dumps(Pose(t, tuple(p)).to_json()), t)
        an.annotate_some()  # a paced robot: the intake is idle between its poses
    an.close()
    symbol_times = {rec.ns_from_stamp(d["timestamp"]) for s, d in outs if s == "grammar"}
    latest, paused = -1, 0
    for s, d in outs:
        t = rec.ns_from_stamp(d["timestamp"])
        if s == "grammar":
            latest = max(latest, t)
        elif s == "annotation" and t not in symbol_times and not d.get("final"):
            paused += 1
            assert t >= latest, f"a pause annotation at {t} ns came after the symbol at {latest} ns"
    assert paused > 0  # the rule published between symbols
    pipe = RobotPipeline(
        model.encoder.lower(), model.base, model.step, max_speed=model.robot_task.max_speed,
        classifier=RollingClassifier.from_models({"behavior": model}),
    )  # fmt: skip
    batch = collect(pipe.push(PoseBatch(run.t, run.xyz)) + pipe.flush())
    live = [rec.Annotation.from_json(d) for s, d in outs if s == "annotation"]
    assert [a.behavior for a in live] == [a.behavior for a in [*batch.annotations, batch.final]]


def test_a_model_with_a_behavior_that_never_moves_saves_and_loads(tmp_path):
    """A ``grip`` during which the arm stands still gives no symbol, so the tracker has no state for
    it while the segment model keeps it as a class: the file ``train`` writes must load."""
    runs = []
    for i in range(6):
        rng = np.random.default_rng([7, i])
        b = _RunBuilder(rng, [0.4, 0.0, 0.1], 100.0)
        b.phase("reach").travel(line([0.1, 0, 0]), 0.1)
        b.phase("grip").dwell(rng.uniform(0.3, 0.6))
        b.phase("lift").travel(line([0, 0, 0.1]), 0.1)
        runs.append(b.run(robot="r", run_id=f"g{i}", source="s", frame_id="w", tracking_m=1e-4, metadata={}))
    task = Task.from_runs(runs)
    with expected_fit_warnings():
        model = fit_task(label_runs(runs, "aff", 19, task.step, task.max_speed), "behavior", encoder="AFF", base=19,
                         step=task.step, max_speed=task.max_speed)  # fmt: skip
    assert "grip" in model.classes and "grip" not in model.tracker.states_
    save_model(model, tmp_path / "grip.pagmodel")
    assert load_model(tmp_path / "grip.pagmodel").classes == model.classes


@pytest.mark.parametrize(
    "field, value, says",
    [
        ("pauses_", lambda p: p[:, :2], "'pauses_' is not 3 rows of 5 integers"),
        ("pauses_", lambda p: p.astype(float), "'pauses_' is not 3 rows"),
        ("pauses_", lambda p: np.vstack([p[:1], p[1:] * 0 + 7]), "a behavior outside -1..4"),
        ("pauses_", lambda p: np.vstack([p[:1] * 0, p[1:]]), "a pause length <= 0 ns"),
        ("pause_theta_", lambda v: float("nan"), "'pause_theta_' is nan"),
        ("pause_theta_", lambda v: "0.1", "'pause_theta_' is '0.1'"),
    ],
)
def test_a_crafted_pause_rule_is_refused_when_the_model_loads(cyclic, tmp_path, field, value, says):
    """The pause rule's arrays index the behaviors and time every pose: a model file whose values are
    not what training makes is a one-line ModelError naming the file, not a run-time fault per pose."""
    import copy

    model = copy.deepcopy(cyclic[0])
    setattr(model.tracker, field, value(getattr(model.tracker, field)))
    model.tracker.__dict__.pop("_pause_cache", None)
    save_model(model, tmp_path / "crafted.pagmodel")
    with pytest.raises(ModelError, match="crafted.pagmodel: tracker field") as err:
        load_model(tmp_path / "crafted.pagmodel")
    assert says in str(err.value) and "\n" not in str(err.value)


def test_a_task_whose_behaviors_alternate_trusts_its_short_window_more():
    """Welding alternates ``align`` and ``weld`` (1-3 seams): the 4-symbol window is right at once
    where the learned chance of staying held the filter in the behavior before for several symbols.
    The choice on the training runs takes an emission power above 1, which tracks the held-out runs
    better than the same tracker at the powers <= 1 (measured: power 2, 87.4% of the frames, against
    86.2% at 1, the power chosen before 2 was a candidate, and 85.3% at 0.5), at the 2 mm step of 30
    symbols a segment (at the 1 mm chosen on 6 runs, power 2 gives 89.0% and power 0.5 90.0%)."""
    runs = welding(12, 2)
    task = Task.from_runs(runs[:6], step=0.002)
    train, test = (label_runs(r, "aff", 19, task.step, task.max_speed) for r in (runs[:6], runs[6:]))
    with expected_fit_warnings():
        model = fit_task(train, "behavior", encoder="AFF", base=19, step=task.step, max_speed=task.max_speed)
    assert model.tracker.emission_power_ > 1.0
    chosen = online_metrics({"behavior": model}, test)["frame_accuracy_all"]
    for power in (0.5, 1.0):
        weaker = copy.deepcopy(model)
        weaker.tracker.emission_power_ = power
        weaker.tracker.__dict__.pop("_linear_cache", None)
        assert chosen >= online_metrics({"behavior": weaker}, test)["frame_accuracy_all"] + 0.005


def _level_or_vertical_runs(n_runs: int, seed: int, vertical: bool):
    """Runs of ``rise`` and ``level`` segments of the same symbols at the same pace: a rise goes up
    or down, a level move any heading, so only the vertical share of the motion tells them apart
    (``vertical``), or (not ``vertical``) both are level and ``rise`` is twice as fast."""
    rng = np.random.default_rng(seed)
    runs = []
    for _ in range(n_runs):
        xyz, t, lab, here, now = [], [], [], rng.uniform(-1, 1, 3), 0
        for k in range(8):
            name = ("rise", "level")[k % 2]
            heading = rng.uniform(0, 2 * np.pi)
            d = [np.cos(heading), np.sin(heading), 0.0]
            if name == "rise" and vertical:
                d = [0.0, 0.0, rng.choice([-1.0, 1.0])]
            dt = 10**8 if vertical or name == "level" else 5 * 10**7
            for _ in range(int(rng.integers(8, 14))):
                here, now = here + 0.01 * np.asarray(d), now + dt
                xyz.append(here)
                t.append(now)
                lab.append(name)
        symbols = rng.integers(0, 19, len(t))
        runs.append(((symbols, np.array(t, dtype=np.int64), np.array(xyz)), np.array(lab)))
    return runs


@pytest.mark.parametrize("vertical", [True, False])
def test_the_vertical_share_of_motion_is_learned_from_only_where_it_tracks_held_out_runs_better(vertical):
    train, test = _level_or_vertical_runs(6, 0, vertical), _level_or_vertical_runs(3, 1, vertical)
    with expected_fit_warnings():
        tracker = BehaviorTracker(base=19, step=0.01, window=8, emission_power=1.0).fit(*zip(*train, strict=True))
    assert tracker.features_.endswith("+vertical") == vertical
    states = np.array(tracker.states_)
    for (s, t, xyz), lab in test:
        rows = window_features(s, t, 19, tracker.window_size, xyz, tracker.step)
        assert (states[tracker.posteriors(rows).argmax(axis=1)] == lab).mean() > 0.8  # without: 0.41-0.68
