"""MCAP writing and reading of every stream of the design."""

import io
import json

import numpy as np
import pytest
from mcap.reader import make_reader

from pagstream import InputError, Run
from pagstream import records as rec
from pagstream.recorders.mcap_io import McapRecordWriter, write_run
from pagstream.recorders.sources import read_runs

from .conftest import REAL_SUCCESS


def sample_run(robot="r1") -> Run:
    t = 1_000_000_000 + np.arange(50, dtype=np.int64) * 5_000_000
    xyz = np.c_[np.linspace(0, 0.05, 50), np.zeros(50), np.ones(50)]
    return Run(
        robot=robot,
        run_id=f"run-{robot}",
        t=t,
        xyz=xyz,
        transitions=[(t[0], "approach"), (t[20], "rotation")],
        wrench_t=t[::2],
        wrench=np.arange(150, dtype=float).reshape(25, 6),
        outcome="failure",
        kind="+x",
        source="test",
    )


def test_write_read_round_trip_with_schemas_and_compressed_chunks(tmp_path):
    run = sample_run()
    path = tmp_path / "r.mcap"
    counts = write_run(run, path)
    assert counts == {"/pag/r1/transition": 2, "/pag/r1/pose": 50, "/pag/r1/wrench": 25, "/pag/r1/outcome": 1}
    with open(path, "rb") as f:
        summ = make_reader(f).get_summary()
    assert {s.name for s in summ.schemas.values()} == {
        "foxglove.PoseInFrame",
        "pag.Transition",
        "pag.Wrench",
        "pag.Outcome",
    }
    assert all(s.encoding == "jsonschema" for s in summ.schemas.values())
    assert all(c.message_encoding == "json" for c in summ.channels.values())
    assert {ci.compression for ci in summ.chunk_indexes} == {"zstd"}
    (back,) = read_runs(path)
    assert np.array_equal(back.t, run.t) and np.array_equal(back.xyz, run.xyz)
    assert back.transitions == run.transitions and np.array_equal(back.wrench, run.wrench)
    assert (back.outcome, back.kind, back.run_id, back.source) == ("failure", "+x", "run-r1", "test")


def test_two_robots_in_one_file(tmp_path):
    buf = io.BytesIO()
    with McapRecordWriter(buf) as w:
        for robot in ("a", "b"):
            for i in range(3):
                w.write_record(robot, rec.Pose(i * 10, (i, 0, 0)))
    path = tmp_path / "two.mcap"
    path.write_bytes(buf.getvalue())
    runs = read_runs(path)
    assert [r.robot for r in runs] == ["a", "b"] and all(r.xyz.shape == (3, 3) for r in runs)


def test_bad_message_names_file_topic_and_index(tmp_path):
    path = tmp_path / "bad.mcap"
    with McapRecordWriter(path) as w:
        w.write_record("r", rec.Pose(1, (0, 0, 0)))
        w.write_raw("/pag/r/pose", "foxglove.PoseInFrame", json.dumps({"timestamp": {"sec": 0, "nsec": 2}}).encode(), 2)
    with pytest.raises(InputError, match=r"bad.mcap: /pag/r/pose message 2: pose must be an object"):
        read_runs(path)


def test_bundled_recording_messages_validate_against_their_own_schemas():
    jsonschema = pytest.importorskip("jsonschema")
    with open(REAL_SUCCESS, "rb") as f:
        for i, (schema, _, m) in enumerate(make_reader(f).iter_messages()):
            if i % 97 == 0:
                jsonschema.validate(json.loads(m.data), json.loads(schema.data))


@pytest.mark.parametrize(
    "payload,needle",
    [
        (b"\xff\xfe", "not JSON"),
        (b"[1, 2]", "expected a JSON object"),
        (b'{"timestamp": {"sec": 1}}', "timestamp.sec and timestamp.nsec"),
        (b'{"timestamp": {"sec": 1, "nsec": 2}, "pose": {"position": {"x": 1, "y": "a", "z": 0}}}', "pose.position.y"),
    ],
)
def test_pose_parser_errors_say_what_is_wrong(payload, needle):
    with pytest.raises(rec.DecodeError, match=needle):
        rec.Pose.from_json(payload)
