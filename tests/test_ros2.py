"""ROS 2 MCAP bags written by the real mcap_ros2 writer: import, analyze --mcap and review read them."""

import json

import pytest
from mcap_ros2.writer import Writer as Ros2Writer

from pagstream.cli import main
from pagstream.recorders.sources import read_run

from .conftest import RECORDINGS
from .proc import outputs_by_robot
from .rrd import rows, store

SEP = "=" * 80 + "\n"
TIME = "MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n"
HEADER = "MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n"
POINT = "MSG: geometry_msgs/Point\nfloat64 x\nfloat64 y\nfloat64 z\n"
QUAT = "MSG: geometry_msgs/Quaternion\nfloat64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n"
VEC3 = "MSG: geometry_msgs/Vector3\nfloat64 x\nfloat64 y\nfloat64 z\n"
POSE_STAMPED = (
    "std_msgs/Header header\ngeometry_msgs/Pose pose\n"
    + SEP
    + HEADER
    + SEP
    + TIME
    + SEP
    + "MSG: geometry_msgs/Pose\nPoint position\nQuaternion orientation\n"
    + SEP
    + POINT
    + SEP
    + QUAT
)
TRANSFORM_STAMPED = (
    "std_msgs/Header header\nstring child_frame_id\ngeometry_msgs/Transform transform\n"
    + SEP
    + HEADER
    + SEP
    + TIME
    + SEP
    + "MSG: geometry_msgs/Transform\nVector3 translation\nQuaternion rotation\n"
    + SEP
    + VEC3
    + SEP
    + QUAT
)
TF_MESSAGE = (
    "geometry_msgs/TransformStamped[] transforms\n" + SEP + "MSG: geometry_msgs/TransformStamped\n" + TRANSFORM_STAMPED
)
STRING = "string data\n"

SOURCE = RECORDINGS / "XX+x0.0085.mcap"


def import_bag(kind, bag, out, *extra):
    """`pagstream import ros1|ros2` with the test bags' topics."""
    args = ["import", kind, str(bag), "--pose-topic", "/ee_pose", "--transition-topic", "/behavior", "-o", str(out)]
    return main([*args, *extra])


def stamp(t):
    return {"sec": int(t) // 10**9, "nanosec": int(t) % 10**9}


def write_bag(path, kind="pose", nan_at=None):
    run = read_run(SOURCE)
    with open(path, "wb") as f:
        w = Ros2Writer(f)
        if kind == "pose":
            sch = w.register_msgdef("geometry_msgs/msg/PoseStamped", POSE_STAMPED)
        else:
            sch = w.register_msgdef("tf2_msgs/msg/TFMessage", TF_MESSAGE)
        st = w.register_msgdef("std_msgs/msg/String", STRING)
        tr = list(run.transitions)
        for i in range(run.t.size):
            t = int(run.t[i])
            while tr and tr[0][0] <= t:
                w.write_message("/behavior", st, {"data": tr.pop(0)[1]}, log_time=t, publish_time=t)
            x, y, z = (float(v) for v in run.xyz[i])
            x = float("nan") if i == nan_at else x
            qx, qy, qz, qw = (float(v) for v in run.quat[i])
            header = {"stamp": stamp(t), "frame_id": "world"}
            if kind == "pose":
                msg = {
                    "header": header,
                    "pose": {"position": {"x": x, "y": y, "z": z}, "orientation": {"x": qx, "y": qy, "z": qz, "w": qw}},
                }
                w.write_message("/ee_pose", sch, msg, log_time=t, publish_time=t)
            else:

                def tf(child, dx, header=header, x=x, y=y, z=z, q=(qx, qy, qz, qw)):
                    return {
                        "header": header,
                        "child_frame_id": child,
                        "transform": {
                            "translation": {"x": x + dx, "y": y, "z": z},
                            "rotation": dict(zip("xyzw", q, strict=True)),
                        },
                    }

                w.write_message(
                    "/tf", sch, {"transforms": [tf("base", 1.0), tf("tool0", 0.0)]}, log_time=t, publish_time=t
                )
        w.finish()
    return run


def test_ros2_bag_gives_the_same_grammar_through_import_analyze_and_review(tmp_path, capsys):
    bag = tmp_path / "ros2run.mcap"
    run = write_bag(bag)
    expected = run.encode().symbol.tolist()
    assert import_bag("ros2", bag, tmp_path / "out", "--robot", "arm1", "--outcome", "failure") == 0
    imported = read_run(tmp_path / "out" / "ros2run.mcap")
    assert imported.robot == "arm1" and imported.outcome == "failure"
    assert (imported.xyz == run.xyz).all() and imported.transitions == run.transitions
    assert imported.encode().symbol.tolist() == expected
    # analyze --mcap takes the bag directly
    assert main(["analyze", "--mcap", str(bag), "--pose-topic", "/ee_pose", "--record", str(tmp_path / "an.mcap")]) == 0
    capsys.readouterr()
    got = outputs_by_robot(tmp_path / "an.mcap")["ros2run"]
    assert [g["symbol"] for g in got["grammar"]] == expected
    # review too
    assert (
        main(
            [
                "review",
                str(bag),
                "--pose-topic",
                "/ee_pose",
                "--transition-topic",
                "/behavior",
                "-o",
                str(tmp_path / "r.rrd"),
            ]
        )
        == 0
    )
    s = store(tmp_path / "r.rrd")
    sym = rows(s, "/robots/ros2run/grammar/symbol")
    assert [v[0] for v in sym.column("/robots/ros2run/grammar/symbol:Scalars:scalars").to_pylist()] == expected
    assert rows(s, "/robots/ros2run/behavior/truth").num_rows == len(run.transitions)
    # and encode, with --json
    capsys.readouterr()
    assert main(["encode", str(bag), "--json"]) == 0  # the only pose topic is found by itself
    assert json.loads(capsys.readouterr().out)[0]["symbols"] == expected


def test_a_nan_pose_in_a_bag_is_left_out_and_counted_by_import_analyze_and_replay_alike(tmp_path, capsys):
    bag = tmp_path / "nan.mcap"
    run = write_bag(bag, nan_at=100)
    assert import_bag("ros2", bag, tmp_path / "out") == 0
    assert f"{run.t.size - 1} poses (1 not finite, left out)" in capsys.readouterr().out
    assert read_run(tmp_path / "out" / "nan.mcap").t.size == run.t.size - 1
    topics = ["--pose-topic", "/ee_pose", "--transition-topic", "/behavior"]
    assert main(["analyze", "--mcap", str(bag), *topics]) == 0
    stats = json.loads(capsys.readouterr().out.strip().splitlines()[-1])["stats"]
    assert stats["totals"]["poses"] == run.t.size - 1


def test_tf_topic_follows_the_child_frame(tmp_path):
    bag = tmp_path / "tf.mcap"
    run = write_bag(bag, kind="tf")
    out = tmp_path / "out"  # not the bag's own folder: the output would be the bag itself (refused)
    assert main(["import", "ros2", str(bag), "--pose-topic", "/tf", "--frame", "tool0", "-o", str(out)]) == 0
    got = read_run(out / "tf.mcap")
    assert (got.xyz == run.xyz).all(), "tool0, not base (shifted by 1 m)"


@pytest.mark.parametrize(
    "args,needle",
    [
        (["--pose-topic", "/nope"], "no topic /nope; the bag has /behavior (std_msgs/msg/String), /ee_pose"),
        (["--pose-topic", "/behavior"], "/behavior is std_msgs/msg/String, not one of"),
        (["--pose-topic", "/ee_pose", "--transition-topic", "/ee_pose"], "not std_msgs/msg/String"),
    ],
)
def test_wrong_topics_are_one_line_errors_listing_what_the_bag_has(tmp_path, capsys, args, needle):
    bag = tmp_path / "b.mcap"
    write_bag(bag)
    assert main(["import", "ros2", str(bag), *args, "-o", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0] and "b.mcap" in err[0]


def write_ros1_bag(path):
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC)
    T = ts.types
    run = read_run(SOURCE)
    with Writer(path) as w:
        pc = w.add_connection("/ee_pose", "geometry_msgs/msg/PoseStamped", typestore=ts)
        sc = w.add_connection("/behavior", "std_msgs/msg/String", typestore=ts)
        tr = list(run.transitions)
        for i in range(run.t.size):
            t = int(run.t[i]) + 1  # rosbag1 rejects time 0
            while tr and tr[0][0] + 1 <= t:
                w.write(sc, t, ts.serialize_ros1(T["std_msgs/msg/String"](data=tr.pop(0)[1]), "std_msgs/msg/String"))
            stamp_ = T["builtin_interfaces/msg/Time"](sec=t // 10**9, nanosec=t % 10**9)
            pose = T["geometry_msgs/msg/Pose"](
                position=T["geometry_msgs/msg/Point"](*(float(v) for v in run.xyz[i])),
                orientation=T["geometry_msgs/msg/Quaternion"](*(float(v) for v in run.quat[i])),
            )
            m = T["geometry_msgs/msg/PoseStamped"](
                header=T["std_msgs/msg/Header"](seq=i, stamp=stamp_, frame_id="world"), pose=pose
            )
            w.write(pc, t, ts.serialize_ros1(m, "geometry_msgs/msg/PoseStamped"))
    return run


def test_ros1_bag_through_rosbags(tmp_path):
    bag = tmp_path / "r1.bag"
    run = write_ros1_bag(bag)
    assert import_bag("ros1", bag, tmp_path / "out") == 0
    got = read_run(tmp_path / "out" / "r1.mcap")
    assert (got.xyz == run.xyz).all() and [b for _, b in got.transitions] == [b for _, b in run.transitions]
    assert got.source == "ros1" and got.encode().symbol.tolist() == run.encode().symbol.tolist()
    assert main(["import", "ros1", str(bag), "--pose-topic", "/nope", "-o", str(tmp_path / "o")]) == 2
