"""ROS inputs a ROS user has: TF chains, more pose types, topics without their slash, ROS 2 SQLite
bags and rosbag2 folders, failure kinds, no silent overwrite, one clock for poses and transitions,
and one-line errors. Every bag is written here with the real writers (mcap_ros2, rosbags)."""

from __future__ import annotations

import numpy as np
import pytest
from mcap_ros2.writer import Writer as Ros2Writer
from rosbags.typesys import Stores, get_typestore
from scipy.spatial.transform import Rotation

from pagstream.cli import main
from pagstream.recorders.ros import RosOptions, is_ros_bag, ros_run
from pagstream.recorders.sources import read_run

from .test_ros2 import import_bag, write_bag

TS2 = get_typestore(Stores.ROS2_HUMBLE)
S = 10**9


def msgdef(msgtype: str) -> str:
    return TS2.generate_msgdef(msgtype, ros_version=2)[0]


def stamp(t: int) -> dict:
    return {"sec": t // S, "nanosec": t % S}


def one_line_error(capsys, argv: list[str], *needles: str) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    for n in needles:
        assert n in err[0], err[0]
    return err[0]


# -- 1. TF chains ------------------------------------------------------------------------------------------------
# world -(static)-> base_link -(dynamic, 100 Hz)-> link1 -(static)-> link2 -(dynamic, 40 Hz)-> tool0
# base_link -(static)-> camera; map -(dynamic)-> odom (another tree)
STATIC = {
    ("world", "base_link"): ((0.5, -0.2, 0.1), Rotation.from_euler("z", 90, degrees=True)),
    ("link1", "link2"): ((0.0, 0.0, 0.3), Rotation.from_euler("x", 30, degrees=True)),
    ("base_link", "camera"): ((0.1, 0.2, 0.8), Rotation.from_euler("zyx", [10, 20, -40], degrees=True)),
}
LINK1_T = np.arange(0, 200) * 10_000_000 + 5 * S  # 100 Hz stamps
TOOL_T = np.arange(0, 80) * 25_000_000 + 5 * S + 3_000_000  # 40 Hz, offset by 3 ms
LOG_DELAY = 4_000_000  # logged 4 ms after the stamp


def link1_pose(t: int):
    s = (t - 5 * S) / S
    return (0.1 * s, 0.05, 0.4), Rotation.from_euler("zy", [40 * s, 10 * np.sin(s)], degrees=True)


def tool_pose(t: int):
    s = (t - 5 * S) / S
    return (0.2 + 0.1 * np.cos(3 * s), 0.02 * s, 0.1), Rotation.from_euler("y", -25 * s, degrees=True)


def tf_msg(parent: str, child: str, t: int, xyz, rot: Rotation) -> dict:
    return {
        "header": {"stamp": stamp(int(t)), "frame_id": parent},
        "child_frame_id": child,
        "transform": {
            "translation": dict(zip("xyz", map(float, xyz), strict=True)),
            "rotation": dict(zip("xyzw", map(float, rot.as_quat()), strict=True)),
        },
    }


def write_tf_bag(path, *, behavior: bool = True) -> None:
    """The tree above: /tf_static once (latched), /tf at two rates, /behavior Strings."""
    tfdef = msgdef("tf2_msgs/msg/TFMessage")
    with open(path, "wb") as f:
        w = Ros2Writer(f)
        tf = w.register_msgdef("tf2_msgs/msg/TFMessage", tfdef)
        st = w.register_msgdef("std_msgs/msg/String", "string data\n")
        statics = [tf_msg(p, c, 0, *v) for (p, c), v in STATIC.items()]
        w.write_message("/tf_static", tf, {"transforms": statics}, log_time=4 * S, publish_time=4 * S)
        events = [(int(t), "link1") for t in LINK1_T] + [(int(t), "tool0") for t in TOOL_T]
        for t, which in sorted(events):
            if which == "link1":
                msg = [
                    tf_msg("base_link", "link1", t, *link1_pose(t)),
                    tf_msg("map", "odom", t, (t / S, 0, 0), Rotation.identity()),
                ]
            else:
                msg = [tf_msg("link2", "tool0", t, *tool_pose(t))]
            w.write_message("/tf", tf, {"transforms": msg}, log_time=t + LOG_DELAY, publish_time=t + LOG_DELAY)
        if behavior:
            for t, b in ((5 * S + 500_000_000, "approach"), (6 * S + LOG_DELAY, "insert")):
                w.write_message("/behavior", st, {"data": b}, log_time=t, publish_time=t)
        w.finish()


def matrix(xyz, rot: Rotation) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3], m[:3, 3] = rot.as_matrix(), xyz
    return m


def expected_chain(base: str) -> tuple[np.ndarray, np.ndarray]:
    """Times and 4x4 poses of tool0 in ``base`` by the rule: every distinct stamp of a moving link,
    the latest transform of the other moving link at or before it, the static ones always."""
    times = np.unique(np.concatenate([LINK1_T, TOOL_T]))
    times = times[times >= max(LINK1_T[0], TOOL_T[0])]
    static = {k: matrix(*v) for k, v in STATIC.items()}
    out = []
    for t in times:
        l1 = LINK1_T[np.searchsorted(LINK1_T, t, side="right") - 1]
        tl = TOOL_T[np.searchsorted(TOOL_T, t, side="right") - 1]
        base_tool = matrix(*link1_pose(int(l1))) @ static[("link1", "link2")] @ matrix(*tool_pose(int(tl)))
        if base == "world":
            base_tool = static[("world", "base_link")] @ base_tool
        elif base == "camera":
            base_tool = np.linalg.inv(static[("base_link", "camera")]) @ base_tool
        out.append(base_tool)
    return times, np.array(out)


@pytest.mark.parametrize("base", ["base_link", "world", "camera"])
def test_tf_chain_composes_every_link_from_base_to_tool(tmp_path, base):
    bag = tmp_path / "tf.mcap"
    write_tf_bag(bag)
    argv = ["import", "ros2", str(bag), "--pose-topic", "/tf", "--frame", "tool0", "--base-frame", base]
    assert main([*argv, "--transition-topic", "/behavior", "-o", str(tmp_path / "out")]) == 0
    got = read_run(tmp_path / "out" / "tf.mcap")
    times, poses = expected_chain(base)
    assert got.t.tolist() == times.tolist(), "one pose per distinct stamp of a moving link, on the header clock"
    assert np.allclose(got.xyz, poses[:, :3, 3], atol=1e-9)
    rot = Rotation.from_quat(got.quat)
    assert np.allclose(rot.as_matrix(), poses[:, :3, :3], atol=1e-9)
    assert got.frame_id == base
    assert (
        got.metadata["ros_tf_chain"]
        == {
            "base_link": "base_link -> link1 -> link2 -> tool0",
            "world": "world -> base_link -> link1 -> link2 -> tool0",
            "camera": "camera -> base_link -> link1 -> link2 -> tool0",
        }[base]
    )
    # transitions moved by the median delay (4 ms) onto the stamps' clock
    assert got.transitions == [(5 * S + 500_000_000 - LOG_DELAY, "approach"), (6 * S, "insert")]


def test_tf_chain_is_the_default_tf_topic_and_frames_without_a_base_keep_todays_behaviour(tmp_path):
    bag = tmp_path / "tf.mcap"
    write_tf_bag(bag)
    chained = ros_run(bag, RosOptions(frame="tool0", base_frame="base_link"))  # no --pose-topic: /tf
    assert chained.metadata["ros_pose_topic"] == "/tf" and chained.metadata["ros_static_topic"] == "/tf_static"
    alone = ros_run(bag, RosOptions(frame="tool0"))  # the tool0 transform in its parent, link2
    assert alone.t.tolist() == TOOL_T.tolist() and alone.frame_id == "link2"
    assert np.allclose(alone.xyz, [tool_pose(int(t))[0] for t in TOOL_T])


def test_times_before_every_link_of_the_chain_is_known_are_counted_and_said(tmp_path, caplog):
    bag = tmp_path / "tf.mcap"
    write_tf_bag(bag)  # link1 moves from 5.000 s, tool0 from 5.003 s: the first link1 stamp has no pose
    got = ros_run(bag, RosOptions(frame="tool0", base_frame="base_link"))
    assert got.metadata["ros_tf_unknown_times"] == "1"
    assert f"{bag}: 1 pose time(s) skipped: before the first transform of link2 -> tool0 on /tf" in caplog.text


@pytest.mark.parametrize(
    "extra,needles",
    [
        (
            ["--frame", "tool0", "--base-frame", "nowhere"],
            [
                "no frame nowhere on /tf and /tf_static; frames in the bag: world, base_link, link1, link2, camera, "
                "map, odom, tool0",
                "(parents: world->base_link, link1->link2, base_link->camera, base_link->link1, map->odom, "
                "link2->tool0)",
            ],
        ),
        (["--frame", "tool0", "--base-frame", "map"], ["no chain from map to tool0; frames in the bag: world"]),
        (["--frame", "link2", "--base-frame", "link1"], ["chain from link1 to link2 is static: no motion"]),
        (
            ["--frame", "nope"],
            ["no transform with child frame nope on /tf; frames on /tf: base_link, link1, map, odom, link2, tool0"],
        ),
        (["--base-frame", "base_link"], ["--base-frame needs --frame"]),
        (["--pose-topic", "/tf"], ["/tf is a TF topic; give --frame"]),
    ],
)
def test_tf_errors_are_one_line_and_list_the_frames(tmp_path, capsys, extra, needles):
    bag = tmp_path / "tf.mcap"
    write_tf_bag(bag)
    one_line_error(capsys, ["import", "ros2", str(bag), *extra, "-o", str(tmp_path / "o")], str(bag), *needles)


# -- 2. more pose types ------------------------------------------------------------------------------------------
POSES = [((0.1 * i, 0.2, 0.3 + 0.01 * i), (0.0, 0.0, np.sin(i / 20), np.cos(i / 20))) for i in range(50)]
TIMES = [7 * S + i * 10_000_000 for i in range(50)]


def pose_fields(xyz, q) -> dict:
    return {"position": dict(zip("xyz", xyz, strict=True)), "orientation": dict(zip("xyzw", q, strict=True))}


@pytest.mark.parametrize("msgtype", ["nav_msgs/msg/Odometry", "geometry_msgs/msg/PoseWithCovarianceStamped"])
def test_odometry_and_pose_with_covariance_give_pose_pose(tmp_path, msgtype):
    bag = tmp_path / "p.mcap"
    with open(bag, "wb") as f:
        w = Ros2Writer(f)
        sch = w.register_msgdef(msgtype, msgdef(msgtype))
        for t, (xyz, q) in zip(TIMES, POSES, strict=True):
            msg = {"header": {"stamp": stamp(t), "frame_id": "odom"}, "pose": {"pose": pose_fields(xyz, q)}}
            if msgtype.endswith("Odometry"):
                msg["child_frame_id"] = "base_link"
            w.write_message("/odom", sch, msg, log_time=t, publish_time=t)
        w.finish()
    assert main(["import", "ros2", str(bag), "-o", str(tmp_path / "out")]) == 0  # the only pose topic
    got = read_run(tmp_path / "out" / "p.mcap")
    assert got.t.tolist() == TIMES and got.frame_id == "odom" and got.metadata["ros_type"] == msgtype
    assert np.allclose(got.xyz, [p for p, _ in POSES]) and np.allclose(got.quat, [q for _, q in POSES])


def test_ros1_odometry_has_the_normalised_type_name(tmp_path):
    from rosbags.rosbag1 import Writer

    ts = get_typestore(Stores.ROS1_NOETIC)
    T = ts.types
    bag = tmp_path / "odom1.bag"
    with Writer(bag) as w:
        c = w.add_connection("/odom", "nav_msgs/msg/Odometry", typestore=ts)
        for i, (t, (xyz, q)) in enumerate(zip(TIMES, POSES, strict=True)):
            pose = T["geometry_msgs/msg/Pose"](
                position=T["geometry_msgs/msg/Point"](*xyz), orientation=T["geometry_msgs/msg/Quaternion"](*q)
            )
            twist = T["geometry_msgs/msg/Twist"](
                linear=T["geometry_msgs/msg/Vector3"](0.0, 0.0, 0.0),
                angular=T["geometry_msgs/msg/Vector3"](0.0, 0.0, 0.0),
            )
            m = T["nav_msgs/msg/Odometry"](
                header=T["std_msgs/msg/Header"](
                    seq=i, stamp=T["builtin_interfaces/msg/Time"](sec=t // S, nanosec=t % S), frame_id="odom"
                ),
                child_frame_id="base_link",
                pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
                twist=T["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=np.zeros(36)),
            )
            w.write(c, t, ts.serialize_ros1(m, "nav_msgs/msg/Odometry"))
    got = ros_run(bag)
    assert got.metadata["ros_type"] == "nav_msgs/msg/Odometry" and got.source == "ros1"
    assert got.t.tolist() == TIMES and np.allclose(got.xyz, [p for p, _ in POSES])


# -- 3. topics with or without the slash -----------------------------------------------------------------------
def test_topics_work_with_or_without_their_leading_slash(tmp_path):
    bag = tmp_path / "b.mcap"
    run = write_bag(bag)
    args = ["import", "ros2", str(bag), "--pose-topic", "ee_pose", "--transition-topic", "behavior"]
    assert main([*args, "-o", str(tmp_path / "out")]) == 0
    got = read_run(tmp_path / "out" / "b.mcap")
    assert (got.xyz == run.xyz).all() and got.transitions == run.transitions
    assert got.metadata["ros_pose_topic"] == "/ee_pose"


# -- 4. ROS 2 SQLite bags and rosbag2 folders --------------------------------------------------------------------
def write_rosbag2(path, storage: str = "sqlite3", *, compress: bool = False, empty: bool = False) -> None:
    """A rosbag2 folder (rosbags' writer): PoseStamped on /ee_pose, String on /behavior."""
    from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer

    T = TS2.types
    plugin = StoragePlugin.SQLITE3 if storage == "sqlite3" else StoragePlugin.MCAP
    w = Writer(path, version=9, storage_plugin=plugin)
    if compress:
        w.set_compression(CompressionMode.MESSAGE, CompressionFormat.ZSTD)
    with w:
        pc = w.add_connection("/ee_pose", "geometry_msgs/msg/PoseStamped", typestore=TS2)
        sc = w.add_connection("/behavior", "std_msgs/msg/String", typestore=TS2)
        if empty:
            return
        w.write(sc, TIMES[0], TS2.serialize_cdr(T["std_msgs/msg/String"](data="reach"), "std_msgs/msg/String"))
        for t, (xyz, q) in zip(TIMES, POSES, strict=True):
            m = T["geometry_msgs/msg/PoseStamped"](
                header=T["std_msgs/msg/Header"](
                    stamp=T["builtin_interfaces/msg/Time"](sec=t // S, nanosec=t % S), frame_id="world"
                ),
                pose=T["geometry_msgs/msg/Pose"](
                    position=T["geometry_msgs/msg/Point"](*xyz), orientation=T["geometry_msgs/msg/Quaternion"](*q)
                ),
            )
            w.write(pc, t, TS2.serialize_cdr(m, "geometry_msgs/msg/PoseStamped"))


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_rosbag2_folders_and_db3_files_are_read(tmp_path, storage, capsys):
    folder = tmp_path / "sq"
    write_rosbag2(folder, storage)
    storage_file = next(folder.glob(f"*.{'db3' if storage == 'sqlite3' else 'mcap'}"))
    for bag in (folder, storage_file):
        assert is_ros_bag(bag)
        assert import_bag("ros2", bag, tmp_path / f"out-{bag.name}") == 0
        got = read_run(tmp_path / f"out-{bag.name}" / f"{bag.stem}.mcap")
        assert got.t.tolist() == TIMES and np.allclose(got.xyz, [p for p, _ in POSES])
        assert got.transitions == [(TIMES[0], "reach")] and got.source == "ros2"
        assert got.metadata["ros_storage"] == storage
    # the other commands read a .db3 file directly too
    capsys.readouterr()
    assert main(["encode", str(storage_file), "--json"]) == 0


def test_compressed_rosbag2_folders_and_unreadable_db3_files_are_one_line_errors(tmp_path, capsys):
    folder = tmp_path / "zbag"
    write_rosbag2(folder, compress=True)
    one_line_error(
        capsys,
        ["import", "ros2", str(folder), "-o", str(tmp_path / "o")],
        f"{folder}: a rosbag2 folder compressed per message (zstd)",
        "ros2 bag convert",
    )
    bad = tmp_path / "bad.db3"
    bad.write_bytes(b"SQLite format 3\x00" + b"\x00" * 200)
    one_line_error(
        capsys,
        ["import", "ros2", str(bad), "-o", str(tmp_path / "o")],
        f"{bad}: not a readable ROS 2 SQLite (.db3) bag",
        "ros2 bag convert",
    )
    plain = tmp_path / "plain"
    plain.mkdir()
    one_line_error(capsys, ["import", "ros2", str(plain), "-o", str(tmp_path / "o")], "without metadata.yaml")


# -- 5. failure kind ---------------------------------------------------------------------------------------------
def test_kind_is_the_ground_truth_failure_kind(tmp_path, capsys):
    bag = tmp_path / "k.mcap"
    write_bag(bag)
    assert import_bag("ros2", bag, tmp_path / "a", "--kind", "collision") == 0
    got = read_run(tmp_path / "a" / "k.mcap")
    assert got.kind == "collision" and got.outcome == "failure"
    assert import_bag("ros2", bag, tmp_path / "b", "--kind", "slip", "--outcome", "failure") == 0
    assert read_run(tmp_path / "b" / "k.mcap").kind == "slip"
    one_line_error(
        capsys,
        ["import", "ros2", str(bag), "--kind", "slip", "--outcome", "success", "-o", str(tmp_path / "c")],
        "--kind slip names how a run failed",
    )


# -- 6. no silent overwrite --------------------------------------------------------------------------------------
def test_two_bags_with_one_name_or_an_existing_output_are_refused_unless_force(tmp_path, capsys):
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    write_bag(tmp_path / "a" / "run.mcap")
    write_bag(tmp_path / "b" / "run.mcap")
    out = tmp_path / "out"
    a, b = str(tmp_path / "a" / "run.mcap"), str(tmp_path / "b" / "run.mcap")
    args = ["import", "ros2", "--pose-topic", "/ee_pose", "-o", str(out)]
    one_line_error(capsys, [*args, a, b], f"{b}: would be imported to run.mcap like {a}; import them into different")
    assert not out.exists(), "refused before any work: nothing written, no empty folder left"
    assert main([*args, a]) == 0
    assert read_run(out / "run.mcap").metadata["ros_pose_topic"] == "/ee_pose"
    one_line_error(capsys, [*args, a], f"{out / 'run.mcap'}: exists already; give --force to overwrite it")
    assert main([*args, a, "--force"]) == 0
    one_line_error(capsys, [*args, a, b, "--force"], "would be imported to run.mcap")  # still: one would be lost
    # the output never replaces a bag, even with --force
    before = (tmp_path / "a" / "run.mcap").read_bytes()
    one_line_error(capsys, [*args[:-1], str(tmp_path / "a"), a, "--force"], "is the bag")
    assert (tmp_path / "a" / "run.mcap").read_bytes() == before


# -- 7. one clock ------------------------------------------------------------------------------------------------
def write_clock_bag(path, *, zero_stamps: bool = False) -> list[int]:
    """Poses stamped by a robot clock 1000 s behind the recorder's, logged 2 ms (a few: 50 ms) later."""
    skew = 1000 * S + 2_000_000
    logs = [t + skew + (48_000_000 if i % 10 == 3 else 0) for i, t in enumerate(TIMES)]
    with open(path, "wb") as f:
        w = Ros2Writer(f)
        ps = w.register_msgdef("geometry_msgs/msg/PoseStamped", msgdef("geometry_msgs/msg/PoseStamped"))
        st = w.register_msgdef("std_msgs/msg/String", "string data\n")
        for i, (t, lg, (xyz, q)) in enumerate(zip(TIMES, logs, POSES, strict=True)):
            if i in (0, 25):  # the behavior that starts with this pose, published with it
                w.write_message("/behavior", st, {"data": f"b{i}"}, log_time=t + skew, publish_time=t + skew)
            msg = {
                "header": {"stamp": stamp(0 if zero_stamps else t), "frame_id": "world"},
                "pose": pose_fields(xyz, q),
            }
            w.write_message("/ee_pose", ps, msg, log_time=lg, publish_time=lg)
        w.finish()
    return logs


def test_transitions_are_moved_onto_the_pose_header_clock(tmp_path):
    bag = tmp_path / "clock.mcap"
    write_clock_bag(bag)
    got = ros_run(bag, RosOptions(transition_topic="behavior"))
    assert got.t.tolist() == TIMES
    assert got.transitions == [(TIMES[0], "b0"), (TIMES[25], "b25")], "at their poses, not 1000 s later"
    assert got.metadata["ros_clock"] == "header stamps"
    assert got.metadata["ros_transition_offset_ns"] == str(1000 * S + 2_000_000)


def test_without_header_stamps_every_time_is_the_log_time(tmp_path):
    bag = tmp_path / "nostamp.mcap"
    logs = write_clock_bag(bag, zero_stamps=True)
    got = ros_run(bag, RosOptions(transition_topic="/behavior"))
    skew = 1000 * S + 2_000_000
    assert got.t.tolist() == sorted(logs) and got.transitions == [(TIMES[0] + skew, "b0"), (TIMES[25] + skew, "b25")]
    assert got.metadata["ros_clock"].startswith("log time")


# -- 8. one-line errors ------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "args,needle",
    [
        (["--pose-topic", "nope"], "no topic nope; the bag has /behavior (std_msgs/msg/String), /ee_pose"),
        (["--pose-topic", "behavior"], "/behavior is std_msgs/msg/String, not one of"),
        (["--pose-topic", "/ee_pose", "--transition-topic", "ee_pose"], "/ee_pose is geometry_msgs/msg/PoseStamped"),
        (["--pose-topic", "/ee_pose", "--frame", "tool0", "--base-frame", "world"], "--base-frame follows TF"),
        (["--frame", "tool0", "--base-frame", "world"], "--base-frame follows TF, but the bag has no TF topic"),
    ],
)
def test_bad_topics_are_one_line_errors(tmp_path, capsys, args, needle):
    bag = tmp_path / "e.mcap"
    write_bag(bag)
    one_line_error(capsys, ["import", "ros2", str(bag), *args, "-o", str(tmp_path / "o")], f"{bag}: ", needle)


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_empty_topics_are_one_line_errors_listing_the_bag(tmp_path, capsys, storage):
    folder = tmp_path / "empty"
    write_rosbag2(folder, storage, empty=True)
    one_line_error(
        capsys,
        ["import", "ros2", str(folder), "--pose-topic", "/ee_pose", "-o", str(tmp_path / "o")],
        f"{folder}: /ee_pose has no messages; the bag has /behavior (std_msgs/msg/String), /ee_pose",
    )


def test_an_empty_transition_topic_is_an_error(tmp_path, capsys):
    from rosbags.rosbag2 import Writer  # a bag whose /behavior holds nothing

    T = TS2.types
    with Writer(tmp_path / "tr", version=9) as w:
        pc = w.add_connection("/ee_pose", "geometry_msgs/msg/PoseStamped", typestore=TS2)
        w.add_connection("/behavior", "std_msgs/msg/String", typestore=TS2)
        m = T["geometry_msgs/msg/PoseStamped"](
            header=T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=1, nanosec=0), frame_id="w"),
            pose=T["geometry_msgs/msg/Pose"](
                position=T["geometry_msgs/msg/Point"](0.0, 0.0, 0.0),
                orientation=T["geometry_msgs/msg/Quaternion"](0.0, 0.0, 0.0, 1.0),
            ),
        )
        w.write(pc, S, TS2.serialize_cdr(m, "geometry_msgs/msg/PoseStamped"))
    one_line_error(
        capsys,
        ["import", "ros2", str(tmp_path / "tr"), "--transition-topic", "behavior", "-o", str(tmp_path / "o")],
        f"{tmp_path / 'tr'}: /behavior has no messages (drop --transition-topic",
    )


def test_an_import_that_writes_nothing_leaves_no_empty_folder(tmp_path, capsys):
    bag = tmp_path / "run.mcap"
    write_bag(bag)
    out = tmp_path / "new" / "out"
    one_line_error(capsys, ["import", "ros2", str(bag), "--pose-topic", "/nowhere", "-o", str(out)], "/nowhere")
    assert not (tmp_path / "new").exists()
