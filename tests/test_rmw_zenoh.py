"""ROS 2 over rmw_zenoh, on 127.0.0.1: Python zenoh sessions set up as rmw_zenoh_cpp sets up its own
(peer, connect to a router, gossip scouting on, multicast off) publish CDR messages (rosbags) on
rmw_zenoh's keys, with its attachment and liveliness tokens, written here from rmw_zenoh's design
doc (not with pagstream's helpers); `analyze --ros2` must give the grammar and annotations that
`import ros2` + `analyze --mcap` give for a bag of the same messages."""

from __future__ import annotations

import json
import struct
import time

import numpy as np
import pytest
import xxhash
import zenoh
import zenoh.ext as zext
from mcap.reader import make_reader
from mcap_ros2.writer import Writer as Ros2Writer
from rosbags.typesys import Stores, get_typestore

from pagstream.analyzers.processes import free_port
from pagstream.cli import main
from pagstream.recorders import rmw_zenoh as rz
from pagstream.recorders.sources import read_run

from .proc import call, finish, last_json, outputs_by_robot, run, start, wait_line
from .test_ros2 import POSE_STAMPED, SOURCE, STRING, TF_MESSAGE

TS = get_typestore(Stores.LATEST)
T = TS.types
T0 = 1_700_000_000 * 10**9
STRING_T = "std_msgs/msg/String"
STRING_HASH = "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"  # rmw_zenoh's design doc


# -- what rmw_zenoh_cpp does, from its design doc ---------------------------------------------------------
def rmw_session(router: str) -> zenoh.Session:
    """DEFAULT_RMW_ZENOH_SESSION_CONFIG, on 127.0.0.1: peer, connect to the router, listen on port 0,
    timestamps on (its TRANSIENT_LOCAL publishers need them)."""
    c = zenoh.Config()
    for k, v in {
        "mode": "peer",
        "connect/endpoints": [router],
        "listen/endpoints": ["tcp/127.0.0.1:0"],
        "scouting/multicast/enabled": False,
        "scouting/gossip/enabled": True,
        "timestamping/enabled": {"router": True, "peer": True, "client": True},
    }.items():
        c.insert_json5(k, json.dumps(v))
    return zenoh.open(c)


def plain_router(listen: str) -> zenoh.Session:
    """A plain zenoh router as DEFAULT_RMW_ZENOH_ROUTER_CONFIG sets it up (gossip on, multicast off)."""
    c = zenoh.Config()
    for k, v in {
        "mode": "router",
        "listen/endpoints": [listen],
        "scouting/multicast/enabled": False,
        "scouting/gossip/enabled": True,
    }.items():
        c.insert_json5(k, json.dumps(v))
    return zenoh.open(c)


def dds(msgtype: str) -> str:
    pkg, kind, name = msgtype.split("/")
    return f"{pkg}::{kind}::dds_::{name}_"


class Ros2Node:
    """A node and its publishers as rmw_zenoh_cpp declares them: NN and MP liveliness tokens, data on
    ``<domain>/<topic>/<dds type>/<RIHS01 hash>``, attachment seq (from 1) | send time | 16 | GID."""

    def __init__(self, session: zenoh.Session, name: str, namespace: str = "/", domain: int = 0):
        self.session, self.name, self.ns, self.domain = session, name, namespace, domain
        self.zid = str(session.info.zid())
        mangled_ns = namespace.replace("/", "%")
        self.head = f"@ros2_lv/{domain}/{self.zid}/0"
        self.tokens = [session.liveliness().declare_token(f"{self.head}/0/NN/%/{mangled_ns}/{name}")]
        self.pubs: list = []

    def publisher(self, topic: str, msgtype: str, transient_local: bool = False) -> Publisher:
        h = TS.hash_rihs01(msgtype)
        fq = (self.ns.rstrip("/") + "/" + topic.strip("/")) if not topic.startswith("/") else topic
        ns = self.ns.replace("/", "%")
        token = f"{self.head}/{10 + len(self.pubs)}/MP/%/{ns}/{self.name}/{fq.replace('/', '%')}/{dds(msgtype)}/{h}"
        token += "/:1:,1:,:,:,," if transient_local else "/::,10:,:,:,,"
        gid = xxhash.xxh3_128_intdigest(token.encode()).to_bytes(16, "little")
        self.tokens.append(self.session.liveliness().declare_token(token))
        key = f"{self.domain}/{fq.strip('/')}/{dds(msgtype)}/{h}"
        qos = {"reliability": zenoh.Reliability.RELIABLE, "congestion_control": zenoh.CongestionControl.BLOCK}
        if transient_local:  # rmw_zenoh: an advanced publisher with a cache, detectable by late subscribers
            cache = zext.CacheConfig(max_samples=1)
            pub = zext.declare_advanced_publisher(self.session, key, cache=cache, publisher_detection=True, **qos)
        else:
            pub = self.session.declare_publisher(key, **qos)
        self.pubs.append(pub)
        return Publisher(pub, msgtype, gid)

    def close(self) -> None:
        for p in self.pubs:
            p.undeclare()
        for t in self.tokens:
            t.undeclare()


class Publisher:
    def __init__(self, pub: zenoh.Publisher, msgtype: str, gid: bytes):
        self.pub, self.msgtype, self.gid, self.seq = pub, msgtype, gid, 0

    def put(self, msg, skip: int = 0) -> None:
        self.seq += 1 + skip
        att = struct.pack("<qqB16s", self.seq, time.time_ns(), 16, self.gid)
        self.pub.put(bytes(TS.serialize_cdr(msg, self.msgtype)), attachment=att)


def header(t: int, frame: str = "world"):
    return T["std_msgs/msg/Header"](
        stamp=T["builtin_interfaces/msg/Time"](sec=t // 10**9, nanosec=t % 10**9), frame_id=frame
    )


def pose_stamped(t: int, xyz, quat):
    p = T["geometry_msgs/msg/Pose"](
        position=T["geometry_msgs/msg/Point"](*map(float, xyz)),
        orientation=T["geometry_msgs/msg/Quaternion"](*map(float, quat)),
    )
    return T["geometry_msgs/msg/PoseStamped"](header=header(t), pose=p)


def transform(t: int, parent: str, child: str, xyz, quat):
    tr = T["geometry_msgs/msg/Transform"](
        translation=T["geometry_msgs/msg/Vector3"](*map(float, xyz)),
        rotation=T["geometry_msgs/msg/Quaternion"](*map(float, quat)),
    )
    return T["geometry_msgs/msg/TransformStamped"](header=header(t, parent), child_frame_id=child, transform=tr)


def absolute_run():
    """The bundled run on an absolute clock (ROS header stamps; a stamp of 0 means none)."""
    run0 = read_run(SOURCE)
    run0.t = run0.t + T0
    run0.transitions = [(t + T0, b) for t, b in run0.transitions]
    return run0


def write_pose_bag(path, run0) -> None:
    """The reference bag: /ee_pose (PoseStamped) and /behavior (String before the pose it starts at)."""
    with open(path, "wb") as f:
        w = Ros2Writer(f)
        ps, st = w.register_msgdef("geometry_msgs/msg/PoseStamped", POSE_STAMPED), w.register_msgdef(STRING_T, STRING)
        trans = list(run0.transitions)
        for i in range(run0.t.size):
            t = int(run0.t[i])
            while trans and trans[0][0] <= t:
                w.write_message("/behavior", st, {"data": trans.pop(0)[1]}, log_time=t, publish_time=t)
            pos = dict(zip("xyz", map(float, run0.xyz[i]), strict=True))
            q = dict(zip("xyzw", map(float, run0.quat[i]), strict=True))
            stamp = {"sec": t // 10**9, "nanosec": t % 10**9}
            msg = {"header": {"stamp": stamp, "frame_id": "world"}, "pose": {"position": pos, "orientation": q}}
            w.write_message("/ee_pose", ps, msg, log_time=t, publish_time=t)
        w.finish()


def wait_for(cond, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.05)


def reference(tmp_path, bag, *ros_args: str) -> dict:
    """`import ros2` of the bag, then `analyze --mcap` of the import: its grammar and annotations."""
    assert main(["import", "ros2", str(bag), *ros_args, "-o", str(tmp_path / "imported")]) == 0
    imported = tmp_path / "imported" / bag.name
    assert main(["analyze", "--mcap", str(imported), "--record", str(tmp_path / "ref.mcap")]) == 0
    return outputs_by_robot(tmp_path / "ref.mcap")


# -- the format, against the design doc's examples ---------------------------------------------------------
def test_keys_tokens_gids_and_attachments_are_rmw_zenohs():
    assert rz.topic_key(0, "/robot1/chatter", "std_msgs/msg/String") == (
        f"0/robot1/chatter/std_msgs::msg::dds_::String_/{STRING_HASH}"
    )
    tk = rz.parse_topic_key(f"2/add_two_ints/example_interfaces::srv::dds_::AddTwoInts_/{STRING_HASH}")
    assert (tk.domain, tk.topic, tk.msgtype) == (2, "/add_two_ints", "example_interfaces/srv/AddTwoInts")
    talker = (
        "@ros2_lv/2/8b20917502ee955ac4476e0266340d5c/0/10/MP/%/%/talker/%chatter/std_msgs::msg::dds_::String_/"
        f"{STRING_HASH}/::,7:,:,:,,"
    )
    e = rz.parse_token(talker)
    assert (e.kind, e.node, e.namespace, e.topic, e.msgtype, e.key) == (
        "MP", "talker", "/", "/chatter", "std_msgs/msg/String", talker,
    )  # fmt: skip
    assert e.gid == xxhash.xxh3_128_intdigest(talker.encode()).to_bytes(16, "little")
    node = rz.parse_token("@ros2_lv/0/aac3178e146ba6f1fc6e6a4085e77f21/0/0/NN/%/%robot1/listener")
    assert (node.kind, node.node_name) == ("NN", "/robot1/listener")
    assert rz.parse_token("@ros2_lv/0/zid/0/0/XX/%/%/n") is None and rz.parse_token("pag/r1/pose") is None
    att = rz.pack_attachment(7, 1_700_000_000_123_456_789, e.gid)
    assert att == struct.pack("<qqB16s", 7, 1_700_000_000_123_456_789, 16, e.gid)  # 33 bytes, as documented
    assert rz.unpack_attachment(att) == rz.Attachment(7, 1_700_000_000_123_456_789, e.gid)
    assert rz.unpack_attachment(att[:-1]) is None and rz.unpack_attachment(None) is None


def test_every_pose_type_decodes_and_bad_messages_are_counted_not_raised():
    faults = []
    src = rz.Ros2Input(pose_topic="/ee_pose", transition_topic="/behavior", fault=lambda *f: faults.append(f[:2]))
    gid = bytes(range(16))

    def feed(topic, msgtype, msg, seq, raw=None):
        data = raw if raw is not None else bytes(TS.serialize_cdr(msg, msgtype))
        return src.sample(rz.topic_key(0, topic, msgtype), data, rz.pack_attachment(seq, 5, gid), now_ns=9)

    ps = pose_stamped(10**9, (1, 2, 3), (0, 0, 0, 1))
    cov = T["geometry_msgs/msg/PoseWithCovariance"](pose=ps.pose, covariance=np.zeros(36))
    odom = T["nav_msgs/msg/Odometry"](
        header=header(2 * 10**9),
        child_frame_id="base",
        pose=cov,
        twist=T["geometry_msgs/msg/TwistWithCovariance"](
            twist=T["geometry_msgs/msg/Twist"](
                T["geometry_msgs/msg/Vector3"](0, 0, 0), T["geometry_msgs/msg/Vector3"](0, 0, 0)
            ),
            covariance=np.zeros(36),
        ),
    )
    out = feed("/cell/ee_pose", "geometry_msgs/msg/PoseStamped", ps, 1)
    out += feed("/cell/ee_pose", "geometry_msgs/msg/PoseWithCovarianceStamped",
                T["geometry_msgs/msg/PoseWithCovarianceStamped"](header=header(3 * 10**9), pose=cov), 1)  # fmt: skip
    out += feed("/cell/ee_pose", "nav_msgs/msg/Odometry", odom, 1)
    assert [k for k, _, _ in out] == ["pag/cell/pose"] * 3  # the namespace names the robot
    assert [json.loads(d)["pose"]["position"] for _, d, _ in out] == [{"x": 1.0, "y": 2.0, "z": 3.0}] * 3
    tr = feed("/cell/behavior", "std_msgs/msg/String", T["std_msgs/msg/String"](data="approach"), 1)
    assert tr[0][0] == "pag/cell/transition" and json.loads(tr[0][1])["behavior"] == "approach"
    assert feed("/cell/ee_pose", "geometry_msgs/msg/PoseStamped", None, 2, raw=b"\x00\x01\x00\x00garbage") == []
    assert feed("/cell/ee_pose", "std_msgs/msg/String", T["std_msgs/msg/String"](data="x"), 3) == []
    assert len(feed("/cell/ee_pose", "geometry_msgs/msg/PoseStamped", ps, 9)) == 1  # a repeat is the pipeline's
    assert faults == [("cell", "bad cdr"), ("cell", "wrong type")]
    # sequence numbers per topic and GID: 1, 2, 3, 9 on /cell/ee_pose lose 5 (4..8) after the first one seen
    assert src.delivery["cell"] == [7, 5]


def test_ros2_topics_tells_an_empty_graph_from_no_router_at_all():
    from pagstream.recorders.zenoh_io import zenoh_config

    ep = f"tcp/127.0.0.1:{free_port()}"
    alone = call("ros2", "topics", "--connect", ep, "--wait", "0.5")
    assert alone.returncode == 2
    assert f"reached no zenoh router or peer at {ep}" in alone.stderr and "no ROS 2 topics seen" not in alone.stdout
    with zenoh.open(zenoh_config(listen=[ep])):  # a peer with no ROS 2 node behind it
        empty = call("ros2", "topics", "--connect", ep, "--wait", "0.5")
    assert empty.returncode == 0, empty.stderr
    assert "no ROS 2 topics seen in domain 0" in empty.stdout


# -- live, end to end ------------------------------------------------------------------------------------
def test_analyze_ros2_gives_the_bags_grammar_and_annotations_and_publishes_ros2_topics(tmp_path):
    bag = tmp_path / "arm1.mcap"
    run0 = absolute_run()
    write_pose_bag(bag, run0)
    ep = f"tcp/127.0.0.1:{free_port()}"
    router = start("router", "--listen", ep)
    procs = [router]
    try:
        wait_line(router, "zenoh router")
        an = start("analyze", "--ros2", "--connect", ep, "--pose-topic", "/ee_pose", "--transition-topic", "/behavior",
                   "--record", str(tmp_path / "live.mcap"), "--idle", "60")  # fmt: skip
        rec = start("record", "--ros2", "--connect", ep, "-o", str(tmp_path / "seen.mcap"))
        procs += [an, rec]
        wait_line(an, "analyzing")
        wait_line(rec, "recording")
        session = rmw_session(ep)
        got: dict[str, list] = {"grammar": [], "annotation": []}

        def on_output(s):
            stream = str(s.key_expr).split("/")[3]
            got[stream].append((TS.deserialize_cdr(s.payload.to_bytes(), "std_msgs/msg/String").data, s.attachment))

        subs = [session.declare_subscriber(f"0/arm1/pag/{k}/std_msgs::msg::dds_::String_/{STRING_HASH}", on_output)
                for k in got]  # fmt: skip
        node = Ros2Node(session, "driver", "/arm1")
        poses = node.publisher("ee_pose", "geometry_msgs/msg/PoseStamped")
        behavior = node.publisher("behavior", "std_msgs/msg/String")
        # rmw_zenoh's topology: the router's gossip tells peers of each other, and data goes peer to peer
        wait_for(lambda: len(list(session.info.peers_zid())) >= 2, 20, "direct links to the analyzer and recorder")
        wait_for(lambda: poses.pub.matching_status.matching and behavior.pub.matching_status.matching, 20, "matching")
        time.sleep(0.5)
        trans, sent = list(run0.transitions), 0
        for i in range(run0.t.size):
            t = int(run0.t[i])
            while trans and trans[0][0] <= t:
                behavior.put(T["std_msgs/msg/String"](data=trans.pop(0)[1]))
                sent += 1
            poses.put(pose_stamped(t, run0.xyz[i], run0.quat[i]))
            sent += 1
        expected = run0.encode().symbol.size
        wait_for(lambda: len(got["grammar"]) >= expected, 30, f"{expected} grammar symbols on /arm1/pag/grammar")
        listing = json.loads(run("ros2", "topics", "--connect", ep, "--json").stdout)
        code, out, err = finish(an)
        assert code == 0, err
        stats = last_json(out)["stats"]
        assert stats["robots"]["arm1"]["received"] == sent and stats["robots"]["arm1"]["lost"] == 0
        wait_for(lambda: any(json.loads(d).get("final") for d, _ in got["annotation"]), 10, "the final annotation")
        assert finish(rec)[0] == 0
        for s in subs:
            s.undeclare()
        node.close()
        session.close()
    finally:
        for p in procs:
            finish(p)
    ref = reference(tmp_path, bag, "--pose-topic", "/ee_pose", "--transition-topic", "/behavior", "--robot", "arm1")
    live = outputs_by_robot(tmp_path / "live.mcap")
    assert live["arm1"]["grammar"] == ref["arm1"]["grammar"] and len(ref["arm1"]["grammar"]) == expected
    assert live["arm1"]["annotation"] == ref["arm1"]["annotation"]
    # the same JSON as ROS 2 topics, with rmw_zenoh's attachment (sequence numbers 1, 2, 3 ...)
    assert [json.loads(d) for d, _ in got["grammar"]] == ref["arm1"]["grammar"]
    assert [json.loads(d) for d, _ in got["annotation"]] == ref["arm1"]["annotation"]
    atts = [rz.unpack_attachment(a.to_bytes()) for _, a in got["grammar"]]
    assert [a.seq for a in atts] == list(range(1, expected + 1)) and len({a.gid for a in atts}) == 1
    topics = listing["topics"]
    assert topics["/arm1/ee_pose"] == {"types": ["geometry_msgs/msg/PoseStamped"], "publishers": 1, "subscriptions": 0}
    assert topics["/arm1/pag/grammar"]["types"] == ["std_msgs/msg/String"] and "/pagstream" in listing["nodes"]
    assert "/arm1/driver" in listing["nodes"]
    # record --ros2 wrote a ROS 2 MCAP bag of what it saw, which import ros2 reads back
    with open(tmp_path / "seen.mcap", "rb") as f:
        r = make_reader(f)
        assert r.get_header().profile == "ros2"
        summ = r.get_summary()
    chans = {c.topic: c for c in summ.channels.values()}
    assert chans["/arm1/ee_pose"].message_encoding == "cdr"
    assert chans["/arm1/ee_pose"].metadata["topic_type_hash"] == TS.hash_rihs01("geometry_msgs/msg/PoseStamped")
    assert "offered_qos_profiles" in chans["/arm1/ee_pose"].metadata
    assert {s.encoding for s in summ.schemas.values()} == {"ros2msg"}
    args = ["--pose-topic", "/arm1/ee_pose", "--transition-topic", "/arm1/behavior", "-o", str(tmp_path / "again")]
    assert main(["import", "ros2", str(tmp_path / "seen.mcap"), *args]) == 0
    again = read_run(tmp_path / "again" / "seen.mcap")
    assert (again.xyz == run0.xyz).all() and (again.t == run0.t).all()
    assert [b for _, b in again.transitions] == [b for _, b in run0.transitions]


def write_tf_bag(path, run0) -> list:
    """base_link -(static)-> link0 -(moving)-> link1 -(moving)-> tool0, one TFMessage per stamp."""
    msgs = [
        (
            "/tf_static",
            int(run0.t[0]),
            [transform(int(run0.t[0]), "base_link", "link0", (0.1, 0, 0.5), (0, 0, 0.3826834, 0.9238795))],
        )
    ]
    for i in range(run0.t.size):
        t = int(run0.t[i])
        a = 0.2 * i / run0.t.size
        tfs = [
            transform(t, "link0", "link1", (0, 0, 0.2), (0, np.sin(a / 2), 0, np.cos(a / 2))),
            transform(t, "link1", "tool0", run0.xyz[i], run0.quat[i]),
        ]
        msgs.append(("/tf", t, tfs))
    with open(path, "wb") as f:
        w = Ros2Writer(f)
        sch = w.register_msgdef("tf2_msgs/msg/TFMessage", TF_MESSAGE)
        for topic, t, tfs in msgs:
            w.write_message(topic, sch, _tf_dict(tfs), log_time=t, publish_time=t)
        w.finish()
    return msgs


def _tf_dict(tfs) -> dict:
    def vec(v, names):
        return {n: float(getattr(v, n)) for n in names}

    return {
        "transforms": [
            {
                "header": {
                    "stamp": {"sec": tf.header.stamp.sec, "nanosec": tf.header.stamp.nanosec},
                    "frame_id": tf.header.frame_id,
                },
                "child_frame_id": tf.child_frame_id,
                "transform": {
                    "translation": vec(tf.transform.translation, "xyz"),
                    "rotation": vec(tf.transform.rotation, "xyzw"),
                },
            }
            for tf in tfs
        ]
    }


def test_tf_chain_through_a_plain_zenoh_router_names_the_robot_by_its_node_and_counts_gaps(tmp_path):
    run0 = absolute_run()
    bag = tmp_path / "ur_driver.mcap"
    msgs = write_tf_bag(bag, run0)
    ref = reference(tmp_path, bag, "--pose-topic", "/tf", "--frame", "tool0", "--base-frame", "base_link")
    expected = len(ref["ur_driver"]["grammar"])
    ep = f"tcp/127.0.0.1:{free_port()}"
    router = plain_router(ep)
    session = rmw_session(ep)
    node = Ros2Node(session, "ur_driver")
    static = node.publisher("/tf_static", "tf2_msgs/msg/TFMessage", transient_local=True)
    static.put(T["tf2_msgs/msg/TFMessage"](transforms=msgs[0][2]))  # before the analyzer starts, as a robot does
    an = start("analyze", "--ros2", "--connect", ep, "--pose-topic", "/tf", "--frame", "tool0", "--base-frame",
               "base_link", "--record", str(tmp_path / "live.mcap"), "--idle", "60")  # fmt: skip
    try:
        wait_line(an, "analyzing")
        symbols = []
        sub = session.declare_subscriber("0/ur_driver/pag/grammar/*/*", symbols.append)
        tf = node.publisher("/tf", "tf2_msgs/msg/TFMessage")
        wait_for(lambda: len(list(session.info.peers_zid())) >= 1, 20, "a direct link to the analyzer")
        wait_for(lambda: tf.pub.matching_status.matching, 20, "the analyzer")
        time.sleep(0.5)
        for i, (_, _, tfs) in enumerate(msgs[1:]):
            tf.put(T["tf2_msgs/msg/TFMessage"](transforms=tfs), skip=2 * (i == 100))
        wait_for(lambda: len(symbols) >= expected, 30, f"{expected} symbols on /ur_driver/pag/grammar")
        code, out, err = finish(an)
        sub.undeclare()
        node.close()
    finally:
        finish(an)
        session.close()
        router.close()
    assert code == 3, err  # the two sequence numbers skipped on /tf are losses: counted, reported, exit 3
    stats = last_json(out)["stats"]
    assert stats["robots"]["ur_driver"]["lost"] == 2 and stats["robots"]["ur_driver"]["received"] == len(msgs)
    assert "2 message(s) lost on /tf" in err
    live = outputs_by_robot(tmp_path / "live.mcap")
    assert live["ur_driver"]["grammar"] == ref["ur_driver"]["grammar"] and ref["ur_driver"]["grammar"]
    assert live["ur_driver"]["annotation"] == ref["ur_driver"]["annotation"]


@pytest.mark.parametrize("args", [["--pose-topic", "/tf"], []])
def test_analyze_ros2_refuses_what_it_cannot_follow_in_one_line(capsys, args):
    assert main(["analyze", "--ros2", "--connect", "tcp/127.0.0.1:9", "--duration", "0", *args]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and ("--frame" in err[0] or "--pose-topic" in err[0])


@pytest.mark.parametrize("base", ["base_link", "world", "camera"])
def test_live_tf_chains_at_two_rates_equal_the_bag_rule(tmp_path, base):
    """The TF tree of test_ros_inputs (static links, two moving links at 100 Hz and 40 Hz, another
    tree beside it), message by message in stamp order: the same poses, bit for bit, as the bag."""
    from pagstream.recorders.ros import RosOptions, ros_run

    from .test_ros_inputs import write_tf_bag as write_tree_bag

    bag = tmp_path / "tree.mcap"
    write_tree_bag(bag, behavior=False)
    faults = []
    src = rz.Ros2Input(pose_topic="/tf", frame="tool0", base_frame=base, fault=lambda *f: faults.append(f))
    poses = []
    with open(bag, "rb") as f:
        for _, ch, m in make_reader(f).iter_messages(log_time_order=False):
            key = rz.topic_key(0, ch.topic, "tf2_msgs/msg/TFMessage")
            poses += [json.loads(d) for _, d, _ in src.sample(key, bytes(m.data), None, now_ns=m.log_time)]
    want = ros_run(bag, RosOptions(pose_topic="/tf", frame="tool0", base_frame=base))
    t = [p["timestamp"]["sec"] * 10**9 + p["timestamp"]["nsec"] for p in poses]
    assert t == want.t.tolist() and {p["frame_id"] for p in poses} == {base}
    assert [list(p["pose"]["position"].values()) for p in poses] == want.xyz.tolist()
    assert [list(p["pose"]["orientation"].values()) for p in poses] == want.quat.tolist()
    assert [f[1] for f in faults] == ["tf chain unknown"]  # the link1 stamp before tool0's first transform


def test_live_tf_chain_skips_are_counted_in_the_analyzers_faults_one_per_pose_time(tmp_path):
    """``analyze --ros2`` on a TF tree whose tool link starts late (its first four transforms not
    received): every pose time the chain could not give (each link1 stamp before tool0's first
    transform) is one ``tf chain unknown`` in the analyzer's fault counters and its stats, like
    every other skipped input."""
    from pagstream.analyzers.live import Analyzer

    from .test_ros_inputs import LINK1_T, LOG_DELAY, TOOL_T
    from .test_ros_inputs import write_tf_bag as write_tree_bag

    bag = tmp_path / "tree.mcap"
    write_tree_bag(bag, behavior=False)
    lost = {int(t) + LOG_DELAY for t in TOOL_T[:4]}
    an = Analyzer()
    src = rz.Ros2Input(pose_topic="/tf", frame="tool0", base_frame="base_link", fault=an.fault, delivery=an.delivery)
    with open(bag, "rb") as f:
        for _, ch, m in make_reader(f).iter_messages(log_time_order=True):
            if m.log_time in lost:
                continue
            key = rz.topic_key(0, ch.topic, "tf2_msgs/msg/TFMessage")
            an.handle_many([(k, d, t, None) for k, d, t in src.sample(key, bytes(m.data), None, now_ns=m.log_time)])
    an.close()
    skipped = int((LINK1_T < TOOL_T[4]).sum())
    assert skipped == 11
    assert an.totals()["faults"] == {"tf chain unknown": skipped}
    assert an.stats()["faults"] == {"ros2": {"tf chain unknown": skipped}}
