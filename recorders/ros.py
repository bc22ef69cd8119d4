"""ROS bags as pagstream runs: ROS 2 MCAP bags (``ros2 bag record -s mcap``, read with
mcap-ros2-support through ``SafeMcapReader``), ROS 2 SQLite bags (a ``.db3`` file or a rosbag2
folder, read with the pure-Python ``rosbags``) and ROS 1 ``.bag`` files (``rosbags`` too).

Poses come from ``geometry_msgs/msg/PoseStamped``, ``geometry_msgs/msg/PoseWithCovarianceStamped``
(``pose.pose``), ``nav_msgs/msg/Odometry`` (``pose.pose``), ``geometry_msgs/msg/TransformStamped`` or
``tf2_msgs/msg/TFMessage``; behavior transitions from ``std_msgs/msg/String`` (the behavior that
starts). Topics match with or without their leading slash.

TF. Without ``base_frame``, a TF topic gives the transform whose ``child_frame_id`` is ``frame``, in
its parent frame. With ``base_frame``, the chain of transforms from ``base_frame`` to ``frame`` is
followed through the TF topic (``/tf``; ``NAME_static`` or ``/tf_static`` for the static ones,
latched: valid at any time), up to their nearest common ancestor and down again, composing
translations and rotations. Timing rule: one pose at every distinct stamp of a dynamic transform
on the chain, composed with the latest transform (by stamp, at or before it) of every other link;
stamps before every link has been seen once are skipped.

Clock. Poses are timed by their header stamps (and put in stamp order: a pose logged late goes
where its stamp puts it). String transitions have no header, so their log times are mapped onto
the pose clock: ``offset`` = the (lower) median over the poses of ``log_time - header stamp`` (a
chained pose's log time: the latest of its transforms'), and a transition logged at ``L`` starts
at ``L - offset``. When a pose's header stamp is zero (or negative) the stamps are taken as absent
and every time (poses and transitions) is the log time. The rule and the offset go into the run's
metadata (``ros_clock``, ``ros_transition_offset_ns``).

Compressed rosbag2 folders (per-file or per-message zstd) are refused: ``rosbags`` decompresses
them without a size bound. (MCAP chunk compression is fine: ``SafeMcapReader`` bounds it.)
"""

from __future__ import annotations

import logging
import os
import struct
from array import array
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path, PurePath
from typing import Any

import numpy as np
from mcap.exceptions import McapError
from mcap_ros2.decoder import DecoderFactory

from pagstream.errors import InputError
from pagstream.records import robot_name
from pagstream.run import Run

from .mcap_io import SafeMcapReader, read_error

log = logging.getLogger(__name__)

__all__ = [
    "RosOptions",
    "is_ros1_bag",
    "is_ros2_bag",
    "is_ros_bag",
    "bag_topics",
    "ros_run",
    "ros2_run",
    "POSE_TYPES",
    "TF_TYPES",
    "TRANSITION_TYPES",
    "TfFollower",
    "pose_items",
    "stamp_ns",
]

POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
POSE_COV = "geometry_msgs/msg/PoseWithCovarianceStamped"
ODOMETRY = "nav_msgs/msg/Odometry"
TRANSFORM_STAMPED = "geometry_msgs/msg/TransformStamped"
TF_TYPES = ("tf2_msgs/msg/TFMessage", "tf/msg/tfMessage")
POSE_TYPES = (POSE_STAMPED, POSE_COV, ODOMETRY, TRANSFORM_STAMPED, *TF_TYPES)
TRANSITION_TYPES = ("std_msgs/msg/String",)
MAX_METADATA_BYTES = 4 * 2**20
"""Largest rosbag2 ``metadata.yaml`` read."""
MAX_LISTED = 40
"""Most frames (or frame links) an error message lists."""
_READ = (OSError, McapError, struct.error, ValueError, EOFError, IndexError, KeyError, TypeError)


@dataclass
class RosOptions:
    """How to read a ROS bag: which topic holds the poses (``None``: the only pose-typed topic),
    the frame to follow on TF topics (and the base frame of a TF chain), the transition topic, the
    robot name, the outcome and the failure kind (a kind without an outcome means a failure)."""

    pose_topic: str | None = None
    frame: str | None = None
    transition_topic: str | None = None
    robot: str | None = None
    outcome: str | None = None
    base_frame: str | None = None
    kind: str | None = None

    @classmethod
    def from_args(cls, args) -> RosOptions:
        """From the options ``pagstream.options.ros`` declares (and ``import``'s ``--robot``, ``--outcome``
        and ``--kind``)."""
        return cls(
            pose_topic=getattr(args, "pose_topic", None),
            frame=getattr(args, "frame", None),
            transition_topic=getattr(args, "transition_topic", None),
            robot=getattr(args, "ros_robot", None),
            outcome=getattr(args, "outcome", None),
            base_frame=getattr(args, "base_frame", None),
            kind=getattr(args, "ros_kind", None),
        )


@dataclass
class _Bag:
    """An open-able bag: its name, ``ros1``/``ros2``, storage, ``{topic: type}`` and a message iterator."""

    name: str
    source: str
    storage: str
    topics: dict[str, str]
    iterate: Callable[[list[str]], Iterator[tuple[str, int, Any]]]


def _one_line(text: object) -> str:
    return " ".join(str(text).split())


# -- which kind of bag -------------------------------------------------------------------------
def bag_topics(path: str | os.PathLike) -> dict[str, str]:
    """``{topic: message type}`` of an MCAP bag (from its summary, else by scanning)."""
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
    """True when the file's channels are CDR-encoded ROS 2 messages (an MCAP bag)."""
    try:
        with open(path, "rb") as f:
            summ = SafeMcapReader(f).get_summary()  # reads no chunk
    except (OSError, McapError, struct.error, ValueError, EOFError):
        return False
    return bool(summ) and any(c.message_encoding == "cdr" for c in summ.channels.values())


def is_ros1_bag(path: str | os.PathLike) -> bool:
    """True for a ROS 1 bag (its first bytes are ``#ROSBAG V2.0``)."""
    try:
        with open(path, "rb") as f:
            return f.read(13) == b"#ROSBAG V2.0\n"
    except OSError:
        return False


def _is_rosbag2_folder(path: str | os.PathLike) -> bool:
    return Path(path).is_dir() and (Path(path) / "metadata.yaml").is_file()


def is_ros_bag(path: str | os.PathLike) -> bool:
    """A ROS 1 bag, a ROS 2 MCAP bag, a ROS 2 ``.db3`` file or a rosbag2 folder."""
    p = Path(path)
    if _is_rosbag2_folder(p) or (p.suffix == ".db3" and p.is_file()):
        return True
    return is_ros1_bag(p) or is_ros2_bag(p)


def _listing(topics: dict[str, str]) -> str:
    return ", ".join(f"{t} ({ty})" for t, ty in sorted(topics.items())) or "none"


# -- readers -----------------------------------------------------------------------------------
def _rosbags_bag(name: str, path: Path, source: str) -> _Bag:
    """A ROS 1 bag or a ROS 2 SQLite bag (file or folder), read with ``rosbags``."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC if source == "ros1" else Stores.LATEST)
    what = "ROS 1 bag" if source == "ros1" else "ROS 2 SQLite (.db3) bag"
    hint = "" if source == "ros1" else "; `ros2 bag convert` turns it into an MCAP bag (storage_id: mcap)"
    try:
        with AnyReader([path], default_typestore=store) as r:
            topics = {c.topic: c.msgtype for c in r.connections}
    except Exception as err:  # rosbags raises its own error types for damaged bags
        raise InputError(f"{name}: not a readable {what} ({type(err).__name__}: {_one_line(err)}){hint}") from err

    def iterate(wanted: list[str]):
        try:
            with AnyReader([path], default_typestore=store) as r:
                conns = [c for c in r.connections if c.topic in wanted]
                for conn, t, raw in r.messages(connections=conns):
                    yield conn.topic, int(t), r.deserialize(raw, conn.msgtype)
        except Exception as err:
            raise InputError(f"{name}: not a readable {what} ({type(err).__name__}: {_one_line(err)})") from err

    storage = "ros1" if source == "ros1" else "sqlite3"
    return _Bag(name, source, storage, topics, iterate)


def _mcap_bag(name: str, files: list[Path]) -> _Bag:
    """A ROS 2 MCAP bag: one file, or the files of a rosbag2 folder in the order its metadata gives."""
    topics: dict[str, str] = {}
    for f in files:
        topics.update(bag_topics(f))

    def iterate(wanted: list[str]):
        for f in files:
            try:
                with open(f, "rb") as fh:
                    reader = SafeMcapReader(fh, decoder_factories=[DecoderFactory()])
                    for _, channel, message, ros in reader.iter_decoded_messages(topics=wanted):
                        yield channel.topic, int(message.log_time), ros
            except _READ as err:
                raise read_error(os.fspath(f), err) from err

    return _Bag(name, "ros2", "mcap", topics, iterate)


def _folder_metadata(name: str) -> dict:
    from ruamel.yaml import YAML  # rosbags' own YAML reader

    meta = Path(name) / "metadata.yaml"
    try:
        if meta.stat().st_size > MAX_METADATA_BYTES:
            raise InputError(f"{meta}: larger than {MAX_METADATA_BYTES // 2**20} MiB; not a rosbag2 metadata file")
        info = YAML(typ="safe").load(meta.read_text(encoding="utf-8"))["rosbag2_bagfile_information"]
        if not isinstance(info, dict):
            raise TypeError("rosbag2_bagfile_information is not a mapping")
        return info
    except InputError:
        raise
    except Exception as err:  # YAML errors, a missing key, a wrong shape
        raise InputError(f"{name}: not a readable rosbag2 folder ({meta.name}: {_one_line(err)})") from err


def _folder_bag(name: str) -> _Bag:
    """A rosbag2 folder: SQLite storage through ``rosbags``, MCAP storage through ``SafeMcapReader``."""
    info = _folder_metadata(name)
    storage = str(info.get("storage_identifier", ""))
    mode = str(info.get("compression_mode") or "").lower()
    if mode not in ("", "none"):
        raise InputError(
            f"{name}: a rosbag2 folder compressed per {mode} ({info.get('compression_format') or '?'}), which "
            "pagstream does not read (no bound on the decompressed size); `ros2 bag convert` it to an "
            "uncompressed bag, or to MCAP storage with chunk compression"
        )
    rel = info.get("relative_file_paths") or []
    if not isinstance(rel, list):
        raise InputError(f"{name}: not a readable rosbag2 folder (relative_file_paths is not a list)")
    files = [Path(name) / PurePath(str(x)).name for x in rel[:10_000]]
    if missing := [str(f) for f in files if not f.is_file()]:
        raise InputError(f"{name}: rosbag2 folder without its storage files {', '.join(missing[:5])}")
    if not files:
        raise InputError(f"{name}: rosbag2 folder whose metadata.yaml names no storage files")
    if storage == "sqlite3":
        return _rosbags_bag(name, Path(name), "ros2")
    if storage == "mcap":
        return _mcap_bag(name, files)
    raise InputError(f"{name}: rosbag2 storage {storage or '(none)'!r}; pagstream reads mcap and sqlite3")


def _open_bag(name: str) -> _Bag:
    p = Path(name)
    if p.is_dir():
        if not _is_rosbag2_folder(p):
            raise InputError(f"{name}: a folder without metadata.yaml, so not a rosbag2 bag folder")
        return _folder_bag(name)
    if not p.exists():
        raise InputError(f"{name}: no such file")
    if is_ros1_bag(p):
        return _rosbags_bag(name, p, "ros1")
    if p.suffix == ".db3":
        return _rosbags_bag(name, p, "ros2")
    if p.name.endswith((".db3.zstd", ".mcap.zstd")):
        raise InputError(f"{name}: a zstd-compressed rosbag2 file; decompress it first (zstd -d {p.name})")
    return _mcap_bag(name, [p])


def ros_run(path: str | os.PathLike, opts: RosOptions | None = None) -> Run:
    """The run in a ROS 1 or ROS 2 bag; InputError listing the bag's topics and types when something is off."""
    return _convert(_open_bag(os.fspath(path)), opts or RosOptions())


ros2_run = ros_run


# -- topics ------------------------------------------------------------------------------------
def _resolve(bag: _Bag, topic: str) -> str:
    """The bag's spelling of ``topic`` (with or without its leading slash)."""
    for cand in (topic, "/" + topic.lstrip("/"), topic.lstrip("/")):
        if cand in bag.topics:
            return cand
    raise InputError(f"{bag.name}: no topic {topic}; the bag has {_listing(bag.topics)}")


def _is_static(topic: str) -> bool:
    return topic.endswith("tf_static")


def _pose_topic(bag: _Bag, opts: RosOptions) -> str:
    if opts.pose_topic is not None:
        topic = _resolve(bag, opts.pose_topic)
        ptype = bag.topics[topic]
        if ptype not in POSE_TYPES:
            kinds = ", ".join(POSE_TYPES)
            raise InputError(f"{bag.name}: {topic} is {ptype}, not one of {kinds}; the bag has {_listing(bag.topics)}")
        if opts.base_frame and ptype not in TF_TYPES:
            raise InputError(f"{bag.name}: --base-frame follows TF, but {topic} is {ptype}, not tf2_msgs/msg/TFMessage")
        return topic
    cands = [t for t, ty in bag.topics.items() if ty in POSE_TYPES and not _is_static(t)]
    if opts.base_frame or opts.frame:  # a frame to follow: the TF topic (for --frame alone: when there is one)
        tf = [t for t in cands if bag.topics[t] in TF_TYPES]
        cands = tf if (tf or opts.base_frame) else cands
    if opts.base_frame and not cands:
        raise InputError(f"{bag.name}: --base-frame follows TF, but the bag has no TF topic: {_listing(bag.topics)}")
    if len(cands) != 1:
        raise InputError(f"{bag.name}: give --pose-topic; the bag has {_listing(bag.topics)}")
    return cands[0]


def _transition_topic(bag: _Bag, opts: RosOptions) -> str | None:
    if opts.transition_topic is None:
        return None
    topic = _resolve(bag, opts.transition_topic)
    if bag.topics[topic] not in TRANSITION_TYPES:
        raise InputError(f"{bag.name}: {topic} is {bag.topics[topic]}, not std_msgs/msg/String")
    return topic


def _static_topic(bag: _Bag, dynamic: str) -> str | None:
    """``NAME_static`` beside TF topic ``NAME``, else ``/tf_static``, when the bag has it as a TF topic."""
    for cand in (dynamic + "_static", "/tf_static"):
        if cand != dynamic and bag.topics.get(cand) in TF_TYPES:
            return cand
    return None


def _ns(stamp) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


# -- conversion --------------------------------------------------------------------------------
def _convert(bag: _Bag, opts: RosOptions) -> Run:
    pose_topic = _pose_topic(bag, opts)
    ptype = bag.topics[pose_topic]
    trans_topic = _transition_topic(bag, opts)
    if opts.base_frame and opts.frame is None:
        raise InputError(f"{bag.name}: --base-frame needs --frame (the tool frame at the end of the chain)")
    if ptype in TF_TYPES and opts.frame is None:
        raise InputError(f"{bag.name}: {pose_topic} is a TF topic; give --frame (the child frame to follow)")
    if opts.base_frame:
        poses, trans, meta = _chain_poses(bag, opts, pose_topic, trans_topic)
    else:
        poses, trans, meta = _topic_poses(bag, opts, pose_topic, ptype, trans_topic)
    if trans_topic is not None and not trans:
        raise InputError(
            f"{bag.name}: {trans_topic} has no messages (drop --transition-topic to import the poses alone)"
        )
    stamps, logs, xyz, quat, frame_id = poses
    t, order, transitions, clock = _clock(stamps, logs, trans)
    meta.update(ros_pose_topic=pose_topic, ros_type=ptype, ros_storage=bag.storage, **clock)
    if trans_topic:
        meta["ros_transition_topic"] = trans_topic
    stem = Path(bag.name).stem or Path(bag.name).resolve().name
    return Run(
        robot=robot_name(opts.robot or stem),
        run_id=stem,
        t=t,
        xyz=np.array(xyz, dtype=float).reshape(-1, 3)[order],
        quat=np.array(quat, dtype=float).reshape(-1, 4)[order],
        frame_id=frame_id or "world",
        transitions=transitions,
        outcome=opts.outcome or ("failure" if opts.kind else None),
        kind=opts.kind,
        source=bag.source,
        metadata=meta,
    )


def _clock(stamps: list[int], logs: list[int], trans: list[tuple[int, str]]):
    """Pose times in time order, that order, transitions on the pose clock and the metadata saying
    how (see the module doc). A pose logged late still goes where its stamp puts it."""
    s, lg = np.array(stamps, dtype=np.int64), np.array(logs, dtype=np.int64)
    if (s <= 0).any():
        order = np.argsort(lg, kind="stable")
        return lg[order], order, trans, {"ros_clock": "log time (header stamps absent)"}
    diff = np.sort(lg - s)
    offset = int(diff[(diff.size - 1) // 2])  # the lower median: an integer, one of the differences
    moved = [(t - offset, b) for t, b in trans]
    order = np.argsort(s, kind="stable")
    return s[order], order, moved, {"ros_clock": "header stamps", "ros_transition_offset_ns": str(offset)}


def _pose_items(ptype: str, ros, frame: str | None) -> list:
    """``(header, position, orientation)`` of the poses in one message."""
    if ptype == POSE_STAMPED:
        return [(ros.header, ros.pose.position, ros.pose.orientation)]
    if ptype in (POSE_COV, ODOMETRY):
        return [(ros.header, ros.pose.pose.position, ros.pose.pose.orientation)]
    tfs = ros.transforms if ptype in TF_TYPES else [ros]
    return [
        (tf.header, tf.transform.translation, tf.transform.rotation)
        for tf in tfs
        if frame is None or tf.child_frame_id == frame
    ]


pose_items = _pose_items
stamp_ns = _ns


def _topic_poses(bag: _Bag, opts: RosOptions, topic: str, ptype: str, trans_topic: str | None):
    """Poses of one topic (for TF: the transform whose child is ``opts.frame``), and the transitions."""
    stamps, logs, xyz, quat, trans = [], [], [], [], []
    frame_id, count, frames = "", 0, _Frames()
    for got, log_time, ros in bag.iterate([topic] + ([trans_topic] if trans_topic else [])):
        if got == trans_topic:
            trans.append((log_time, str(ros.data)))
            continue
        count += 1
        try:
            if ptype in TF_TYPES or ptype == TRANSFORM_STAMPED:
                frames.add_all(ros.transforms if ptype in TF_TYPES else [ros])
            for header, p, q in _pose_items(ptype, ros, opts.frame):
                stamps.append(_ns(header.stamp))
                logs.append(log_time)
                xyz.append((float(p.x), float(p.y), float(p.z)))
                quat.append((float(q.x), float(q.y), float(q.z), float(q.w)))
                frame_id = frame_id or str(header.frame_id)
        except (AttributeError, TypeError, ValueError) as err:
            raise InputError(f"{bag.name}: a message on {topic} does not read as {ptype} ({_one_line(err)})") from err
    if not count:
        raise InputError(f"{bag.name}: {topic} has no messages; the bag has {_listing(bag.topics)}")
    if not stamps:
        raise InputError(
            f"{bag.name}: no transform with child frame {opts.frame} on {topic}; {frames.describe('on ' + topic)}"
            if opts.frame
            else f"{bag.name}: no poses on {topic}"
        )
    return (stamps, logs, xyz, quat, frame_id), trans, {}


# -- TF chains ---------------------------------------------------------------------------------
class _Frames:
    """The TF tree seen so far: every frame (in the order first seen) and each child's parent."""

    def __init__(self) -> None:
        self.order: dict[str, None] = {}
        self.parent: dict[str, str] = {}

    def add(self, parent: str, child: str) -> None:
        self.order.setdefault(parent)
        self.order.setdefault(child)
        self.parent[child] = parent

    def add_all(self, transforms) -> None:
        for tf in transforms:
            self.add(str(tf.header.frame_id), str(tf.child_frame_id))

    def describe(self, where: str = "in the bag") -> str:
        def cap(items: list[str]) -> str:
            more = f", ... ({len(items) - MAX_LISTED} more)" if len(items) > MAX_LISTED else ""
            return ", ".join(items[:MAX_LISTED]) + more

        if not self.order:
            return f"no frames {where}"
        links = [f"{p}->{c}" for c, p in self.parent.items()]
        return f"frames {where}: {cap(list(self.order))} (parents: {cap(links)})"

    def up(self, frame: str) -> list[str]:
        """``frame`` and its ancestors up to the root (a loop in a malformed tree stops the walk)."""
        out, seen = [frame], {frame}
        for _ in range(len(self.parent)):
            p = self.parent.get(out[-1])
            if p is None or p in seen:
                break
            out.append(p)
            seen.add(p)
        return out

    def chain(self, base: str, tool: str) -> tuple[list[tuple[str, str]], list[tuple[str, str]]] | None:
        """``(links from the common ancestor down to base, links from it down to tool)``, or None."""
        up_base, up_tool = self.up(base), self.up(tool)
        on_base = {f: i for i, f in enumerate(up_base)}
        for j, f in enumerate(up_tool):
            if f in on_base:
                down_base = [(self.parent[c], c) for c in reversed(up_base[: on_base[f]])]
                down_tool = [(self.parent[c], c) for c in reversed(up_tool[:j])]
                return down_base, down_tool
        return None


class _Link:
    """Every transform of one parent->child link: stamps, log times and (x y z qx qy qz qw)."""

    def __init__(self) -> None:
        self.stamp, self.log, self.pose = array("q"), array("q"), array("d")

    def add(self, stamp: int, log: int, tf) -> None:
        p, q = tf.transform.translation, tf.transform.rotation
        self.stamp.append(stamp)
        self.log.append(log)
        self.pose.extend((p.x, p.y, p.z, q.x, q.y, q.z, q.w))

    def at(self, i: int) -> tuple[float, ...]:
        return tuple(self.pose[7 * i : 7 * i + 7])


def _read_tf(bag: _Bag, dynamic: str, static: str | None, trans_topic: str | None):
    """``(frames, dynamic links, static links, transitions, count of dynamic messages)``."""
    frames, links, statics, trans, count = _Frames(), {}, {}, [], 0
    topics = [dynamic] + [t for t in (static, trans_topic) if t]
    for got, log_time, ros in bag.iterate(topics):
        if got == trans_topic:
            trans.append((log_time, str(ros.data)))
            continue
        try:
            frames.add_all(ros.transforms)
            for tf in ros.transforms:
                key = (str(tf.header.frame_id), str(tf.child_frame_id))
                if got == static:
                    statics[key] = _Link()
                    statics[key].add(0, log_time, tf)  # latched: the last one holds at any time
                else:
                    links.setdefault(key, _Link()).add(_ns(tf.header.stamp), log_time, tf)
        except (AttributeError, TypeError, ValueError) as err:
            raise InputError(f"{bag.name}: a message on {got} does not read as a TFMessage ({_one_line(err)})") from err
        count += got == dynamic
    return frames, links, statics, trans, count


def _chain_poses(bag: _Bag, opts: RosOptions, dynamic: str, trans_topic: str | None):
    """Poses of ``opts.frame`` in ``opts.base_frame`` along the TF chain (timing rule: module doc)."""
    static = _static_topic(bag, dynamic)
    frames, links, statics, trans, count = _read_tf(bag, dynamic, static, trans_topic)
    where = dynamic + (f" and {static}" if static else "")
    if not count:
        raise InputError(f"{bag.name}: {dynamic} has no messages; the bag has {_listing(bag.topics)}")
    for f in (opts.base_frame, opts.frame):
        if f not in frames.order:
            raise InputError(f"{bag.name}: no frame {f} on {where}; {frames.describe()}")
    chain = frames.chain(opts.base_frame, opts.frame)
    if chain is None:
        raise InputError(f"{bag.name}: no chain from {opts.base_frame} to {opts.frame}; {frames.describe()}")
    down_base, down_tool = chain
    moving = [e for e in down_base + down_tool if e in links]
    if not moving:
        raise InputError(f"{bag.name}: the chain from {opts.base_frame} to {opts.frame} is static: no motion")
    use_log = any(min(links[e].stamp) <= 0 for e in moving)
    poses, unknown = _walk(links, statics, moving, down_base, down_tool, use_log)
    if not len(poses[0]):
        raise InputError(f"{bag.name}: no time at which every link from {opts.base_frame} to {opts.frame} is known")
    path = " -> ".join(_names(opts.base_frame, down_base, down_tool))
    meta = {"ros_frame": opts.frame, "ros_base_frame": opts.base_frame, "ros_tf_chain": path}
    if unknown:
        late = max(moving, key=lambda e: min(links[e].log if use_log else links[e].stamp))
        meta["ros_tf_unknown_times"] = str(unknown)
        log.warning(
            "%s: %d pose time(s) skipped: before the first transform of %s -> %s on %s, the chain %s is not known",
            bag.name, unknown, *late, dynamic, path,
        )  # fmt: skip
    if static:
        meta["ros_static_topic"] = static
    return (*poses, opts.base_frame), trans, meta


class TfFollower:
    """The TF rules above, one message at a time, for a live TF stream (``rmw_zenoh``): feed each
    TFMessage's transforms as they arrive (``static`` for ``/tf_static``) and get the poses they give,
    as ``(stamp ns, (x, y, z), (qx, qy, qz, qw), frame_id)``.

    Without ``base_frame``: every transform whose child is ``frame``, in its parent. With it: for every
    distinct stamp of the message's transforms on the chain from ``base_frame`` to ``frame``, one pose
    composed of each link's latest transform (static ones hold at any time), once every link is
    known. This equals the bag rule when each link's transforms arrive in stamp order and the moving
    links of one stamp come in one message (what ``robot_state_publisher`` sends); a stamp of 0 (none)
    is replaced by ``fallback_ns`` (the send time)."""

    def __init__(self, frame: str, base_frame: str | None = None):
        self.frame, self.base_frame = frame, base_frame
        self.frames = _Frames()
        self.latest: dict[tuple[str, str], np.ndarray] = {}  # link -> (1, 7) x y z qx qy qz qw
        self.static: dict[tuple[str, str], np.ndarray] = {}
        self._chain: tuple[list, list] | None = None
        self._links = 0
        self.skipped = 0  # stamps on the chain's links that gave no pose: some link not known yet
        self.missing = ""  # what was missing at the last skip

    def add(self, transforms, *, static: bool = False, fallback_ns: int = 0) -> list[tuple]:
        if self.base_frame is None:
            items = _pose_items(TF_TYPES[0], _Transforms(transforms), self.frame)
            return [
                (_ns(h.stamp) or fallback_ns, (p.x, p.y, p.z), (q.x, q.y, q.z, q.w), str(h.frame_id))
                for h, p, q in items
            ]
        stamps: dict[int, None] = {}
        self.frames.add_all(transforms)
        if len(self.frames.parent) != self._links:  # the tree grew: the chain may be known now
            self._links = len(self.frames.parent)
            self._chain = self.frames.chain(self.base_frame, self.frame)
        on_chain = set() if self._chain is None else set(self._chain[0] + self._chain[1])
        for tf in transforms:
            key = (str(tf.header.frame_id), str(tf.child_frame_id))
            p, q = tf.transform.translation, tf.transform.rotation
            (self.static if static else self.latest)[key] = np.array([[p.x, p.y, p.z, q.x, q.y, q.z, q.w]], float)
            if not static and key in on_chain:
                t = _ns(tf.header.stamp)
                stamps[t if t > 0 else fallback_ns] = None
        if self._chain is None:
            self._skip(0 if static else len({_ns(tf.header.stamp) for tf in transforms}), "a chain")
            return []
        if not stamps:
            return []
        down_base, down_tool = self._chain
        pose = {e: self.latest.get(e, self.static.get(e)) for e in down_base + down_tool}
        if any(v is None for v in pose.values()):
            self._skip(len(stamps), ", ".join(f"{a} -> {b}" for (a, b), v in pose.items() if v is None))
            return []
        out = _compose(_inverse(_compose_down(pose, down_base, 1)), _compose_down(pose, down_tool, 1))[0]
        return [(t, tuple(out[:3].tolist()), tuple(out[3:].tolist()), self.base_frame) for t in stamps]

    def _skip(self, n: int, what: str) -> None:
        if n:
            self.skipped += n
            self.missing = f"no transform yet for {what} from {self.base_frame} to {self.frame}"


class _Transforms:
    """A TFMessage-like holder, so ``_pose_items`` reads a list of transforms."""

    def __init__(self, transforms) -> None:
        self.transforms = transforms


def _names(base: str, down_base: list[tuple[str, str]], down_tool: list[tuple[str, str]]) -> list[str]:
    """Frame names from base up to the common ancestor and down to the tool."""
    common = down_base[0][0] if down_base else base
    return [c for _, c in reversed(down_base)] + [common] + [c for _, c in down_tool]


def _walk(links, statics, moving, down_base, down_tool, use_log: bool):
    """``((stamps, logs, xyz, quat), skipped)``: one pose per distinct time of a moving link's
    transforms, each link at its latest transform at or before that time (equal times: the last in
    the bag); the log time of a pose is the latest log time of the transforms it was composed from.
    ``skipped``: the times before every moving link has a transform (no pose can be composed)."""
    when = {e: np.frombuffer(links[e].log if use_log else links[e].stamp, dtype=np.int64) for e in moving}
    times = np.unique(np.concatenate(list(when.values())))
    known = np.ones(times.size, dtype=bool)
    logs = np.zeros(times.size, dtype=np.int64)
    pose = {}
    for e in moving:
        order = np.argsort(when[e], kind="stable")
        idx = np.searchsorted(when[e][order], times, side="right") - 1
        known &= idx >= 0
        pick = order[np.maximum(idx, 0)]
        pose[e] = np.frombuffer(links[e].pose, dtype=float).reshape(-1, 7)[pick]
        logs = np.maximum(logs, np.frombuffer(links[e].log, dtype=np.int64)[pick])
    n = int(known.sum())
    for e in down_base + down_tool:
        pose[e] = pose[e][known] if e in pose else np.tile(statics[e].at(0), (n, 1))
    out = _compose(_inverse(_compose_down(pose, down_base, n)), _compose_down(pose, down_tool, n))
    t, logs = times[known], logs[known]
    if use_log:  # stamps 0: every time is the log time (see _clock)
        return (np.zeros(n, dtype=np.int64), t, out[:, :3], out[:, 3:]), int(times.size - n)
    return (t, logs, out[:, :3], out[:, 3:]), int(times.size - n)


# -- rigid transforms: (n, 7) arrays of x y z qx qy qz qw (quaternions x, y, z, w) -------------------
def _unit(q: np.ndarray) -> np.ndarray:
    norm = np.linalg.norm(q, axis=1, keepdims=True)
    out = q / np.where(norm > 0, norm, 1.0)
    out[~(norm[:, 0] > 0)] = (0.0, 0.0, 0.0, 1.0)  # a zero (or NaN) quaternion: no rotation
    return out


def _qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ax, ay, az, aw = a.T
    bx, by, bz, bw = b.T
    return np.stack(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ],
        axis=1,
    )


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross product of (n, 3) arrays: ``np.cross``'s arithmetic without its per-call cost
    (~90 µs), which a live TF stream pays a few times per message."""
    a0, a1, a2 = a[:, 0], a[:, 1], a[:, 2]
    b0, b1, b2 = b[:, 0], b[:, 1], b[:, 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=1)


def _rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    u, w = q[:, :3], q[:, 3:]
    t = 2 * _cross(u, v)
    return v + w * t + _cross(u, t)


def _compose(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a * b``: b's pose (in a's child frame) expressed in a's parent frame."""
    qa, qb = _unit(a[:, 3:]), _unit(b[:, 3:])
    return np.hstack([a[:, :3] + _rotate(qa, b[:, :3]), _unit(_qmul(qa, qb))])


def _inverse(a: np.ndarray) -> np.ndarray:
    qi = _unit(a[:, 3:]) * (-1.0, -1.0, -1.0, 1.0)
    return np.hstack([-_rotate(qi, a[:, :3]), qi])


def _compose_down(pose: dict, links: list[tuple[str, str]], n: int) -> np.ndarray:
    out = np.tile((0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0), (n, 1))
    for e in links:
        out = _compose(out, pose[e])
    return out
