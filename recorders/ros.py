"""ROS bags as pagstream runs: ROS 2 MCAP bags (``ros2 bag record -s mcap``, read with
mcap-ros2-support) and ROS 1 ``.bag`` files (read with the pure-Python ``rosbags``).

Poses from ``geometry_msgs/msg/PoseStamped``, ``geometry_msgs/msg/TransformStamped`` or
``tf2_msgs/msg/TFMessage`` (the transform whose ``child_frame_id`` is ``frame``); behavior
transitions from ``std_msgs/msg/String`` (the behavior that starts, at the message's log time).
Times are the messages' header stamps (ns).
"""

from __future__ import annotations

import os
import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from mcap.exceptions import McapError
from mcap_ros2.decoder import DecoderFactory

from pagstream.errors import InputError
from pagstream.records import robot_name
from pagstream.run import Run

from .mcap_io import SafeMcapReader, read_error

__all__ = ["RosOptions", "is_ros1_bag", "is_ros2_bag", "is_ros_bag", "bag_topics", "ros_run", "ros2_run", "POSE_TYPES"]

POSE_TYPES = ("geometry_msgs/msg/PoseStamped", "geometry_msgs/msg/TransformStamped", "tf2_msgs/msg/TFMessage")
TRANSITION_TYPES = ("std_msgs/msg/String",)


@dataclass
class RosOptions:
    """How to read a ROS bag: which topic holds the poses (``None``: the only pose-typed topic),
    the child frame for TF topics, the transition topic, the robot name and the outcome."""

    pose_topic: str | None = None
    frame: str | None = None
    transition_topic: str | None = None
    robot: str | None = None
    outcome: str | None = None

    @classmethod
    def from_args(cls, args) -> RosOptions:
        """From the options ``pagstream.options.ros`` declares (and ``import``'s ``--robot``/``--outcome``)."""
        return cls(
            pose_topic=getattr(args, "pose_topic", None),
            frame=getattr(args, "frame", None),
            transition_topic=getattr(args, "transition_topic", None),
            robot=getattr(args, "ros_robot", None),
            outcome=getattr(args, "outcome", None),
        )


def bag_topics(path: str | os.PathLike) -> dict[str, str]:
    """``{topic: message type}`` of a bag (from its summary, else by scanning)."""
    name = os.fspath(path)
    try:
        with open(name, "rb") as f:
            r = SafeMcapReader(f)  # chunks within the size caps only (a bag may be hostile)
            summ = r.get_summary()
            if summ is not None:
                return {
                    c.topic: summ.schemas[c.schema_id].name
                    for c in summ.channels.values()
                    if c.schema_id in summ.schemas
                }
            return {ch.topic: sc.name for sc, ch, _ in r.iter_messages() if sc}
    except (OSError, McapError, struct.error, ValueError, EOFError) as err:
        raise read_error(name, err) from err


def is_ros2_bag(path: str | os.PathLike) -> bool:
    """True when the file's channels are CDR-encoded ROS 2 messages."""
    try:
        with open(path, "rb") as f:
            summ = SafeMcapReader(f).get_summary()  # reads no chunk
    except (OSError, McapError, struct.error, ValueError, EOFError):
        return False
    return bool(summ) and any(c.message_encoding == "cdr" for c in summ.channels.values())


def _listing(topics: dict[str, str]) -> str:
    return ", ".join(f"{t} ({ty})" for t, ty in sorted(topics.items())) or "none"


def is_ros1_bag(path: str | os.PathLike) -> bool:
    """True for a ROS 1 bag (its first bytes are ``#ROSBAG V2.0``)."""
    try:
        with open(path, "rb") as f:
            return f.read(13) == b"#ROSBAG V2.0\n"
    except OSError:
        return False


def is_ros_bag(path: str | os.PathLike) -> bool:
    return is_ros1_bag(path) or is_ros2_bag(path)


def _ros1_reader(name: str):
    """``(topics, iterate(topics) -> (topic, log_time ns, message))`` of a ROS 1 bag."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC)
    try:
        with AnyReader([Path(name)], default_typestore=store) as r:
            topics = {c.topic: c.msgtype for c in r.connections}
    except Exception as err:  # rosbags raises its own error types for damaged bags
        raise InputError(f"{name}: not a readable ROS 1 bag ({type(err).__name__}: {err})") from err

    def iterate(wanted: list[str]):
        with AnyReader([Path(name)], default_typestore=store) as r:
            conns = [c for c in r.connections if c.topic in wanted]
            for conn, t, raw in r.messages(connections=conns):
                yield conn.topic, int(t), r.deserialize(raw, conn.msgtype)

    return topics, iterate


def _ros2_reader(name: str):
    topics = bag_topics(name)

    def iterate(wanted: list[str]):
        try:
            with open(name, "rb") as f:
                reader = SafeMcapReader(f, decoder_factories=[DecoderFactory()])
                for _, channel, message, ros in reader.iter_decoded_messages(topics=wanted):
                    yield channel.topic, int(message.log_time), ros
        except (OSError, McapError, struct.error, ValueError, EOFError, IndexError) as err:
            raise read_error(name, err) from err

    return topics, iterate


def ros_run(path: str | os.PathLike, opts: RosOptions | None = None) -> Run:
    """The run in a ROS 1 or ROS 2 bag; InputError listing the bag's topics and types when something is off."""
    name = os.fspath(path)
    topics, iterate = _ros1_reader(name) if is_ros1_bag(name) else _ros2_reader(name)
    return _convert(name, topics, iterate, opts or RosOptions())


ros2_run = ros_run


def _convert(name: str, topics: dict[str, str], iterate, opts: RosOptions) -> Run:
    pose_topic = opts.pose_topic
    if pose_topic is None:
        candidates = [t for t, ty in topics.items() if ty in POSE_TYPES]
        if len(candidates) != 1:
            raise InputError(f"{name}: give --pose-topic; the bag has {_listing(topics)}")
        pose_topic = candidates[0]
    if pose_topic not in topics:
        raise InputError(f"{name}: no topic {pose_topic}; the bag has {_listing(topics)}")
    ptype = topics[pose_topic]
    if ptype not in POSE_TYPES:
        raise InputError(
            f"{name}: {pose_topic} is {ptype}, not one of {', '.join(POSE_TYPES)}; the bag has {_listing(topics)}"
        )
    if opts.transition_topic is not None:
        if opts.transition_topic not in topics:
            raise InputError(f"{name}: no topic {opts.transition_topic}; the bag has {_listing(topics)}")
        if topics[opts.transition_topic] not in TRANSITION_TYPES:
            raise InputError(
                f"{name}: {opts.transition_topic} is {topics[opts.transition_topic]}, not std_msgs/msg/String"
            )
    wanted = [pose_topic] + ([opts.transition_topic] if opts.transition_topic else [])
    t, xyz, quat, transitions, frame_id = [], [], [], [], ""
    if ptype == "tf2_msgs/msg/TFMessage" and opts.frame is None:
        raise InputError(f"{name}: {pose_topic} is a TF topic; give --frame (the child frame to follow)")
    for topic, log_time, ros in iterate(wanted):
        if topic == opts.transition_topic:
            transitions.append((log_time, str(ros.data)))
            continue
        if ptype == "geometry_msgs/msg/PoseStamped":
            items = [(ros.header, ros.pose.position, ros.pose.orientation)]
        else:
            tfs = ros.transforms if ptype == "tf2_msgs/msg/TFMessage" else [ros]
            items = [
                (tf.header, tf.transform.translation, tf.transform.rotation)
                for tf in tfs
                if opts.frame is None or tf.child_frame_id == opts.frame
            ]
        for header, p, q in items:
            t.append(int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec))
            xyz.append((p.x, p.y, p.z))
            quat.append((q.x, q.y, q.z, q.w))
            frame_id = frame_id or header.frame_id
    if not t:
        raise InputError(f"{name}: no poses on {pose_topic}" + (f" for frame {opts.frame}" if opts.frame else ""))
    return Run(
        robot=robot_name(opts.robot or Path(name).stem),
        run_id=Path(name).stem,
        t=np.array(t, dtype=np.int64),
        xyz=np.array(xyz, dtype=float),
        quat=np.array(quat, dtype=float),
        frame_id=frame_id or "world",
        transitions=transitions,
        outcome=opts.outcome,
        source="ros1" if is_ros1_bag(name) else "ros2",
        metadata={"ros_pose_topic": pose_topic, "ros_type": ptype},
    )
