"""Poses batched per message (``pag/<robot>/poses``, ``pag.PoseBatch``): the same analysis as one
pose per message, faults included, and replay's schedule (batches, stagger, loops)."""

import json

import jsonschema
import numpy as np
import pytest

from pagstream import records as rec
from pagstream.analyzers.live import Analyzer
from pagstream.analyzers.model_files import load_models
from pagstream.errors import DecodeError
from pagstream.recorders.replay import fleet_plan, replay_schedule
from pagstream.recorders.sources import read_run

from .conftest import RECORDINGS
from .rrd import file_sink, ns, rows, store

TWO = [RECORDINGS / "20160930-HIRO_ERROR-06.mcap", RECORDINGS / "XX.mcap"]


def test_pose_batch_round_trip_and_schema():
    run = read_run(TWO[1])
    payload = rec.PoseBatch(run.t[:50], run.xyz[:50], run.quat[:50], run.frame_id).to_json()
    jsonschema.validate(payload, rec.PoseBatch.SCHEMA)
    b = rec.PoseBatch.from_json(rec.dumps(payload))
    assert b.t_ns.tolist() == run.t[:50].tolist() and b.frame_id == run.frame_id
    assert np.array_equal(b.xyz, run.xyz[:50]) and np.array_equal(b.quat, run.quat[:50])
    assert [p.t_ns for p in b.poses()] == run.t[:50].tolist()
    assert rec.PoseBatch.from_json(
        rec.dumps({"timestamps": [rec.stamp(5)], "positions": [[1, 2, 3]]})
    ).quat.tolist() == [[0, 0, 0, 1]]


@pytest.mark.parametrize(
    "payload,needle",
    [
        ({"positions": [[0, 0, 0]]}, "timestamps must be a list"),
        ({"timestamps": [], "positions": []}, "timestamps must be a list of 1 to"),
        ({"timestamps": [{"sec": 1, "nsec": 0}] * 2, "positions": [[0, 0, 0]]}, "positions must be a list of 2"),
        ({"timestamps": [{"sec": 1, "nsec": 0}], "positions": [[0, 0]]}, "positions must hold lists of 3 numbers"),
        ({"timestamps": [{"sec": 1, "nsec": 0}], "positions": [["a", 0, 0]]}, "lists of 3 numbers"),
        ({"timestamps": [{"sec": -1, "nsec": 0}], "positions": [[0, 0, 0]]}, "timestamp out of range"),
        ({"timestamps": [{"sec": 1, "nsec": 0}], "positions": [[0, 0, 0]], "orientations": [[0, 0, 1]]}, "orient"),
    ],
)
def test_bad_batches_say_what_is_wrong(payload, needle):
    with pytest.raises(DecodeError, match=needle):
        rec.PoseBatch.from_json(json.dumps(payload).encode())


def _poses_with_faults(run):
    """The run's poses with a NaN pose, a duplicate and a backwards time every ~40 poses."""
    out = []
    for i in range(run.t.size):
        t, p = int(run.t[i]), run.xyz[i]
        out.append((t, p))
        if i % 41 == 5:
            out.append((t, p + 0.05))  # duplicate time
        if i % 43 == 7:
            out.append((t - 10_000_000, p + 0.05))  # backwards
        if i % 47 == 9:
            out.append((t + 1, np.array([np.nan, 0.0, 0.0])))
    return out


def _analyze(messages, rrd):
    outs = []
    sink = file_sink(rrd, "batches")
    an = Analyzer(models=load_models(), emit=lambda r, s, d, lt, att: outs.append((r, s, d)), sink=sink)
    for key, data in messages:
        an.handle(key, data, 0)
    an.close()
    sink.close()
    return outs, an.stats()


def test_batched_messages_give_the_single_pose_analysis_faults_included(tmp_path):
    runs = [read_run(p) for p in TWO]
    single, batched = [], []
    for k, run in enumerate(runs):
        poses = _poses_with_faults(run)
        single += [(f"pag/r{k}/pose", json.dumps(rec.Pose(t, tuple(p)).to_json()).encode()) for t, p in poses]
        for lo in range(0, len(poses), 7):
            chunk = poses[lo : lo + 7]
            payload = rec.PoseBatch([t for t, _ in chunk], [p for _, p in chunk]).to_json()
            batched.append((f"pag/r{k}/poses", json.dumps(payload).encode()))  # NaN as the token
        end = rec.dumps(rec.Outcome(int(run.t[-1]), run.outcome).to_json())
        single.append((f"pag/r{k}/outcome", end))
        batched.append((f"pag/r{k}/outcome", end))
    a, stats_a = _analyze(single, tmp_path / "single.rrd")
    b, stats_b = _analyze(batched, tmp_path / "batched.rrd")
    assert a == b and len(a) > 100
    assert stats_a == stats_b
    faults = stats_a["faults"]["r0"]
    assert faults["nonfinite"] > 10 and faults["duplicate"] > 10 and faults["backwards"] > 10
    assert stats_a["robots"]["r0"]["poses"] == runs[0].t.size
    sa, sb = store(tmp_path / "single.rrd"), store(tmp_path / "batched.rrd")
    for entity in ("/robots/r0/position/x", "/robots/r1/grammar/symbol", "/robots/r1/outcome/score"):
        ra, rb = rows(sa, entity), rows(sb, entity)
        assert ra.num_rows > 0 and ns(ra) == ns(rb)
        assert ra.column("sample").to_pylist() == rb.column("sample").to_pylist()


def test_replay_schedule_batches_poses_and_staggers_robots():
    plan = fleet_plan(TWO)
    plain = replay_schedule(plan)
    n_poses = sum(1 for *_, key, _ in plain if key.endswith("/pose"))
    batched = replay_schedule(plan, batch=16)
    keys = [key for _, _, key, _ in batched]
    assert not any(k.endswith("/pose") for k in keys)
    sizes = [len(json.loads(d)["timestamps"]) for _, _, k, d in batched if k.endswith("/poses")]
    assert sum(sizes) == n_poses and max(sizes) == 16
    # every message but the poses is still sent, and a batch ends at a transition
    assert sorted(k for k in keys if not k.endswith("/poses")) == sorted(
        k for _, _, k, _ in plain if not k.endswith("/pose")
    )
    for robot in ("robot-0", "robot-1"):
        mine = [(k.rsplit("/", 1)[1], d) for _, _, k, d in batched if f"/{robot}/" in k]
        for i, (stream, d) in enumerate(mine):
            if stream == "transition":
                t_tr = rec.Transition.from_json(d).t_ns
                before = [rec.PoseBatch.from_json(x).t_ns for s, x in mine[:i] if s == "poses"]
                after = [rec.PoseBatch.from_json(x).t_ns for s, x in mine[i:] if s == "poses"]
                assert all(b.max() < t_tr for b in before) and all(a.min() >= t_tr for a in after)
    # robot 1 of 2 starts half the stagger later; a second loop comes after the first
    staggered = replay_schedule(plan, stagger=2.0)
    first = {k.split("/")[1]: t for t, _, k, _ in reversed(staggered)}
    assert first["robot-0"] == 0 and first["robot-1"] == 1_000_000_000
    looped = replay_schedule(plan, loops=2)
    assert len(looped) == 2 * len(plain)
    r1 = [rec.Pose.from_json(d).t_ns for _, _, k, d in looped if k == "pag/robot-1/pose"]
    assert np.all(np.diff(r1) > 0)


def test_a_live_robot_whose_poses_lack_an_orientation_is_analysed_counted_and_told_once(tmp_path, caplog):
    run = read_run(TWO[0])
    zero = {"x": 0.0, "y": 0.0, "z": 0.0, "w": 0.0}  # a driver that does not know the orientation
    msgs = []
    for i, (t, p) in enumerate(zip(run.t.tolist(), run.xyz.tolist(), strict=True)):
        d = rec.Pose(t, tuple(p)).to_json()
        if i < 30:
            d["pose"]["orientation"] = zero
        msgs.append(("pag/r0/pose", json.dumps(d).encode()))
    msgs.append(("pag/r0/outcome", rec.dumps(rec.Outcome(int(run.t[-1]), run.outcome).to_json())))
    with caplog.at_level("WARNING", logger="pagstream"):
        outs, stats = _analyze(msgs, tmp_path / "r.rrd")
    assert stats["robots"]["r0"]["orientations_held"] == 30 and stats["robots"]["r0"]["poses"] == run.t.size
    assert "orientation" not in stats["faults"].get("r0", {})  # kept, not refused
    said = [r.getMessage() for r in caplog.records if "orientation" in r.getMessage()]
    assert len(said) == 1 and "robot r0: 30 pose(s)" in said[0], said
    assert sum(1 for _, s, d in outs if s == "annotation" and json.loads(d).get("final")) == 1
