"""ROS 2 robots over rmw_zenoh (``RMW_IMPLEMENTATION=rmw_zenoh_cpp``): no bag, no bridge.

What this module knows of rmw_zenoh (``ros2/rmw_zenoh``, ``docs/design.md``,
``rmw_zenoh_cpp/src/detail/liveliness_utils.cpp``, ``attachment_helpers.cpp``,
``rmw_publisher_data.cpp``):

* a topic's data travels on ``<domain_id>/<fully qualified name without its leading slash>/<DDS
  type name>/<type hash>``, e.g. ``0/arm1/ee_pose/geometry_msgs::msg::dds_::PoseStamped_/RIHS01_…``;
  the DDS type name of ``pkg/msg/Name`` is ``pkg::msg::dds_::Name_``, the type hash REP-2016's
  ``RIHS01_<sha256 hex>`` (computed here by ``rosbags``: ``hash_rihs01``);
* the payload is CDR with its 4-byte encapsulation header (what ``rosbags`` ``serialize_cdr`` and
  ``deserialize_cdr`` read and write, and what ROS 2 MCAP bags hold);
* every sample carries a 33-byte attachment written with zenoh's ``ext`` serializer: the sequence
  number (int64 little-endian, 1, 2, 3 … per publisher), the source timestamp (int64 ns since the
  UNIX epoch), the publisher GID (a length byte, 16, then 16 bytes);
* every node, publisher, subscription, service and client holds a liveliness token
  ``@ros2_lv/<domain>/<zid>/<node id>/<entity id>/<kind>/<enclave>/<namespace>/<node name>``
  followed, for all but nodes, by ``/<topic>/<DDS type>/<type hash>/<qos>``; kinds ``NN`` node,
  ``MP`` publisher, ``MS`` subscription, ``SS`` service server, ``SC`` service client; names are
  mangled (``/`` becomes ``%``; an empty namespace or enclave is ``%``); ``@ros2_lv`` is a
  hermetic chunk, so ``**`` never matches it;
* an entity's GID is the XXH3-128 hash of its token's key (low 64 bits, then high 64 bits, each
  little-endian), so a sample's GID names its publisher's token, and through it the node;
* sessions are peers that connect to a router on ``tcp/localhost:7447`` with gossip scouting on and
  multicast scouting off (``DEFAULT_ROUTER``; pagstream's ``zenoh_config`` does the same for a
  peer given ``--connect``).

What pagstream does with it: ``Ros2Input`` turns samples of the pose, TF and transition topics
into the design's input messages (the same ``import ros2`` accepts, decoded by ``recorders.ros``'s
rules), with the robot named by ``--robot``, else the topic's namespace, else the publishing node;
``Ros2Outputs`` publishes the grammar and annotations as ``std_msgs/msg/String`` topics with the
attachment and tokens rmw_zenoh expects; ``Graph`` lists what liveliness tokens show;
``Ros2BagWriter`` writes what it sees as a ROS 2 MCAP bag.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import xxhash
import zenoh
import zenoh.ext as zext

from pagstream import records as rec
from pagstream.errors import InputError

from .ros import POSE_TYPES, TF_TYPES, TRANSITION_TYPES, TfFollower, pose_items, stamp_ns

__all__ = [
    "ADMIN_SPACE",
    "DEFAULT_ROUTER",
    "Attachment",
    "Entity",
    "Graph",
    "Ros2Input",
    "Ros2Outputs",
    "Ros2BagWriter",
    "dds_type",
    "ros_type",
    "type_hash",
    "topic_key",
    "parse_topic_key",
    "pack_attachment",
    "unpack_attachment",
    "parse_token",
    "cdr_encode",
    "cdr_decode",
]

log = logging.getLogger(__name__)

ADMIN_SPACE = "@ros2_lv"
DEFAULT_ROUTER = "tcp/localhost:7447"
"""Where an rmw_zenoh session connects by default (``ros2 run rmw_zenoh_cpp rmw_zenohd`` listens there)."""
KINDS = {"NN": "node", "MP": "publisher", "MS": "subscription", "SS": "service server", "SC": "service client"}
STRING = "std_msgs/msg/String"
QOS = "::,10:,:,:,,"
"""rmw_zenoh's compact QoS of a reliable, volatile, keep-last-10 endpoint (as ``ros2 topic echo`` uses)."""
GID_SIZE = 16
MAX_ENTITIES = 100_000
"""Most liveliness tokens ``Graph`` keeps (they come from the network)."""
MAX_CDR_BYTES = 16 * 2**20
"""Largest payload decoded (a pose message is ~100 bytes; a TFMessage of a big robot a few kB)."""


def session_defaults(a) -> None:
    """rmw_zenoh's session defaults for a command given no endpoint: ``ZENOH_SESSION_CONFIG_URI`` (the
    variable rmw_zenoh reads) as the config file, else connect to ``DEFAULT_ROUTER`` as a peer
    (``zenoh_config`` then keeps gossip scouting on and multicast scouting off, like rmw_zenoh)."""
    if a.zenoh_config or a.connect or a.listen:
        return
    if os.environ.get("ZENOH_SESSION_CONFIG_URI"):
        a.zenoh_config = os.environ["ZENOH_SESSION_CONFIG_URI"]
    else:
        a.connect = [DEFAULT_ROUTER]


# -- names, types, keys --------------------------------------------------------------------------------
@lru_cache(maxsize=1)
def typestore():
    """The ``rosbags`` type store of the latest ROS 2 distribution (messages, CDR, hashes, msgdefs)."""
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.LATEST)


def dds_type(msgtype: str) -> str:
    """``geometry_msgs/msg/PoseStamped`` -> ``geometry_msgs::msg::dds_::PoseStamped_``."""
    pkg, kind, name = msgtype.split("/")
    return f"{pkg}::{kind}::dds_::{name}_"


def ros_type(dds: str) -> str | None:
    """The inverse of ``dds_type``; None for a name that is not a DDS type name."""
    parts = dds.split("::")
    if len(parts) != 4 or parts[2] != "dds_" or not parts[3].endswith("_") or len(parts[3]) < 2:
        return None
    return f"{parts[0]}/{parts[1]}/{parts[3][:-1]}"


@lru_cache(maxsize=256)
def type_hash(msgtype: str) -> str:
    """REP-2016 type hash ``RIHS01_<64 hex>`` of a message type (KeyError for a type rosbags lacks)."""
    return typestore().hash_rihs01(msgtype)


def mangle(name: str) -> str:
    return name.replace("/", "%")


def demangle(name: str) -> str:
    return name.replace("%", "/")


def topic_key(domain: int, topic: str, msgtype: str) -> str:
    """The key rmw_zenoh publishes ``topic`` (``/arm1/ee_pose``) of ``msgtype`` on."""
    return f"{int(domain)}/{topic.strip('/')}/{dds_type(msgtype)}/{type_hash(msgtype)}"


@dataclass(frozen=True)
class TopicKey:
    domain: int
    topic: str  # fully qualified, with its leading slash
    dds_type: str
    type_hash: str

    @property
    def msgtype(self) -> str | None:
        return ros_type(self.dds_type)


def parse_topic_key(key: str) -> TopicKey | None:
    """``TopicKey`` of an rmw_zenoh data key, None when it is not one."""
    chunks = key.split("/")
    if len(chunks) < 4 or not chunks[0].isdigit() or not chunks[-1].startswith("RIHS"):
        return None
    return TopicKey(int(chunks[0]), "/" + "/".join(chunks[1:-2]), chunks[-2], chunks[-1])


def topic_selector(domain: int, topic: str) -> str:
    """Key expression of ``topic`` in any namespace, of any type and type hash (``0/**/ee_pose/*/*``)."""
    return f"{int(domain)}/**/{topic.strip('/')}/*/*"


# -- CDR -------------------------------------------------------------------------------------------------
def cdr_encode(msgtype: str, msg: Any) -> bytes:
    """CDR bytes (with the encapsulation header) of a rosbags message object (``typestore().types``)."""
    return bytes(typestore().serialize_cdr(msg, msgtype))


def cdr_decode(msgtype: str, data: bytes):
    """The rosbags message object of CDR ``data``; ValueError (with the reason) when it does not read."""
    if len(data) > MAX_CDR_BYTES:
        raise ValueError(f"{len(data)} bytes, more than {MAX_CDR_BYTES // 2**20} MiB")
    try:
        return typestore().deserialize_cdr(data, msgtype)
    except Exception as err:  # rosbags raises struct/index/unicode errors for truncated or wrong data
        raise ValueError(f"not a CDR {msgtype} ({type(err).__name__}: {err})") from None


# -- attachment ------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Attachment:
    """What rmw_zenoh attaches to every sample: sequence number, source time (ns), publisher GID."""

    seq: int
    source_ns: int
    gid: bytes


def pack_attachment(seq: int, source_ns: int, gid: bytes) -> bytes:
    """The 33 bytes (zenoh ``ext`` serialization of int64, int64, 16 bytes)."""
    return zext.z_serialize((zext.Int64(seq), zext.Int64(source_ns), bytes(gid))).to_bytes()


def unpack_attachment(data: bytes | None) -> Attachment | None:
    """The attachment of an rmw_zenoh sample; None when absent or not in that format."""
    if data is None or len(data) != 17 + GID_SIZE:
        return None
    try:
        seq, t, gid = zext.z_deserialize(tuple[zext.Int64, zext.Int64, bytes], zenoh.ZBytes(data))
    except (zext.ZDeserializeError, ValueError, TypeError):
        return None
    return Attachment(int(seq), int(t), bytes(gid)) if len(gid) == GID_SIZE else None


# -- liveliness tokens -----------------------------------------------------------------------------------
@dataclass(frozen=True)
class Entity:
    """One liveliness token: a node (``NN``) or an endpoint (``MP``, ``MS``, ``SS``, ``SC``) of a node."""

    domain: int
    zid: str
    nid: str
    eid: str
    kind: str
    enclave: str
    namespace: str
    node: str
    topic: str | None = None
    dds_type: str | None = None
    type_hash: str | None = None
    qos: str | None = None

    @property
    def key(self) -> str:
        parts = [ADMIN_SPACE, str(self.domain), self.zid, self.nid, self.eid, self.kind]
        parts += [mangle(self.enclave), mangle(self.namespace), mangle(self.node)]
        if self.kind != "NN":
            parts += [mangle(x or "") for x in (self.topic, self.dds_type, self.type_hash)] + [self.qos or ""]
        return "/".join(parts)

    @property
    def gid(self) -> bytes:
        """The GID rmw_zenoh derives from the token (XXH3-128 of its key, low then high 64 bits, LE)."""
        return xxhash.xxh3_128_intdigest(self.key.encode()).to_bytes(16, "little")

    @property
    def msgtype(self) -> str | None:
        return ros_type(self.dds_type) if self.dds_type else None

    @property
    def node_name(self) -> str:
        """The node's fully qualified name (``/arm1/driver``)."""
        return self.namespace.rstrip("/") + "/" + self.node


def parse_token(key: str) -> Entity | None:
    """The entity of a liveliness token key; None for anything else."""
    parts = key.split("/")
    if len(parts) < 9 or parts[0] != ADMIN_SPACE or parts[5] not in KINDS or not parts[1].isdigit():
        return None
    if any(not p for p in parts[:9]):
        return None
    head = (int(parts[1]), parts[2], parts[3], parts[4], parts[5], demangle(parts[6]), demangle(parts[7]))
    if parts[5] == "NN":
        return Entity(*head, demangle(parts[8])) if len(parts) == 9 else None
    if len(parts) != 13:
        return None
    return Entity(*head, demangle(parts[8]), demangle(parts[9]), demangle(parts[10]), demangle(parts[11]), parts[12])


class Graph:
    """The ROS 2 graph as liveliness tokens show it: entities by key, publishers by GID."""

    def __init__(self, domain: int = 0):
        self.domain = int(domain)
        self.entities: dict[str, Entity] = {}
        self._by_gid: dict[bytes, Entity] = {}

    @property
    def selector(self) -> str:
        return f"{ADMIN_SPACE}/{self.domain}/**"

    def update(self, key: str, alive: bool = True) -> Entity | None:
        e = parse_token(key)
        if e is None or e.domain != self.domain:
            return None
        if not alive:
            self.entities.pop(key, None)
            return e
        if key not in self.entities and len(self.entities) < MAX_ENTITIES:
            self.entities[key] = e
            if e.kind == "MP":
                self._by_gid[e.gid] = e
        return e

    def on_sample(self, s: zenoh.Sample) -> None:
        """A liveliness subscriber's callback: a token appears (PUT) or goes (DELETE)."""
        self.update(str(s.key_expr), s.kind == zenoh.SampleKind.PUT)

    def publisher(self, gid: bytes) -> Entity | None:
        return self._by_gid.get(gid)

    def topics(self) -> dict[str, dict[str, Any]]:
        """``{topic: {"types": [...], "publishers": n, "subscriptions": n}}`` (message topics only)."""
        out: dict[str, dict[str, Any]] = {}
        for e in self.entities.values():
            if e.kind not in ("MP", "MS") or e.topic is None:
                continue
            t = out.setdefault(e.topic, {"types": [], "publishers": 0, "subscriptions": 0})
            name = e.msgtype or e.dds_type
            if name not in t["types"]:
                t["types"].append(name)
            t["publishers" if e.kind == "MP" else "subscriptions"] += 1
        return dict(sorted(out.items()))

    def nodes(self) -> list[str]:
        return sorted({e.node_name for e in self.entities.values() if e.kind == "NN"})

    def load(self, session: zenoh.Session, timeout: float = 2.0) -> None:
        """The tokens alive now: a liveliness subscriber (with history) and a liveliness query, for
        ``timeout`` seconds (a session just opened learns of a router's tokens as they propagate)."""
        deadline = time.monotonic() + timeout
        lock = threading.Lock()

        def on_sample(s: zenoh.Sample) -> None:
            with lock:
                self.on_sample(s)

        sub = session.liveliness().declare_subscriber(self.selector, on_sample, history=True)
        try:
            for reply in session.liveliness().get(self.selector, timeout=timeout):
                if reply.ok is not None:
                    with lock:
                        self.update(str(reply.ok.key_expr))
            time.sleep(max(deadline - time.monotonic(), 0.0))
        finally:
            sub.undeclare()


# -- input: samples to the design's messages -------------------------------------------------------------
def _chunks(topic: str) -> list[str]:
    return [c for c in topic.split("/") if c]


class Ros2Input:
    """rmw_zenoh samples of a pose (or TF) topic and a transition topic -> pagstream input messages.

    ``sample(key, payload, attachment)`` returns ``[(pag key, JSON bytes, log time ns)]`` for the
    analyzer's ``handle``: poses from the types ``import ros2`` takes (``recorders.ros`` rules,
    header stamps as times; a zero stamp takes the sample's source time), ``/tf_static`` for TF
    chains, and transitions from ``std_msgs/msg/String``, put on the pose clock: the send time
    minus the latest pose's (send time - stamp), never before that pose. Sequence numbers are
    counted per key and publisher GID from the first one seen: a gap is a loss (``delivery``,
    ``robot -> [received, lost]``), a repeat or a late one is not counted twice. A message that
    does not decode, or has another type, is reported through ``fault(robot, kind, detail)``."""

    def __init__(
        self,
        *,
        pose_topic: str,
        domain: int = 0,
        transition_topic: str | None = None,
        frame: str | None = None,
        base_frame: str | None = None,
        robot: str | None = None,
        graph: Graph | None = None,
        fault: Callable[[str, str, str], None] | None = None,
        delivery: dict[str, list[int]] | None = None,
    ):
        self.domain, self.frame, self.base_frame = int(domain), frame, base_frame
        self.robot = rec.robot_name(robot) if robot else None
        self.graph = graph if graph is not None else Graph(domain)
        self.fault = fault or (lambda robot, kind, detail: log.warning("robot %s: %s (%s)", robot, kind, detail))
        self.delivery = delivery if delivery is not None else {}
        self.pose = _chunks(pose_topic)
        self.transition = _chunks(transition_topic) if transition_topic else None
        if not self.pose:
            raise InputError(f"--pose-topic {pose_topic!r}: not a topic name")
        self.tf = self.pose[-1] in ("tf", "tf_static")
        if (self.tf or base_frame) and not frame:
            raise InputError(f"--pose-topic {pose_topic} is a TF topic; give --frame (the child frame to follow)")
        self.static = self.pose[:-1] + ["tf_static"] if self.tf and base_frame else None
        self.ledger: dict[tuple[str, bytes], list[int]] = {}  # (key, gid) -> [next seq, received, lost]
        self._robots: dict[tuple[str, bytes], str] = {}
        self._tf: dict[str, TfFollower] = {}
        self._clock: dict[str, tuple[int, int]] = {}  # robot -> (latest pose stamp, its send time)

    @classmethod
    def from_args(cls, a, **kw) -> Ros2Input:
        """From ``analyze --ros2``'s options (``options.ros`` and ``options.ros2``, ``--robot``)."""
        if not a.pose_topic:
            raise InputError("--ros2 needs --pose-topic (`pagstream ros2 topics` lists the topics it can see)")
        return cls(
            pose_topic=a.pose_topic, domain=a.domain, transition_topic=a.transition_topic, frame=a.frame,
            base_frame=a.base_frame, robot=a.robot, **kw,
        )  # fmt: skip

    def selectors(self) -> list[str]:
        names = [self.pose] + [c for c in (self.static, self.transition) if c]
        return [topic_selector(self.domain, "/".join(c)) for c in names]

    def _match(self, chunks: list[str]) -> tuple[str, list[str]] | None:
        """``(role, namespace chunks)`` of a topic this input reads."""
        for role, want in (("pose", self.pose), ("static", self.static), ("transition", self.transition)):
            if want and len(chunks) >= len(want) and chunks[len(chunks) - len(want) :] == want:
                return role, chunks[: len(chunks) - len(want)] or want[:-1]
        return None

    def robot_of(self, key: str, namespace: list[str], att: Attachment | None) -> str:
        """``--robot``, else the topic's namespace, else the publishing node's name, else ``ros2``."""
        gid = att.gid if att else b""
        name = self._robots.get((key, gid))
        if name is None:
            pub = self.graph.publisher(gid) if att else None
            if self.robot:
                name = self.robot
            elif namespace:
                name = rec.robot_name("_".join(namespace))
            elif pub is not None:
                name = rec.robot_name("_".join(_chunks(pub.node_name)))
            else:
                name = "ros2"
            if len(self._robots) < 65_536:
                self._robots[(key, gid)] = name
        return name

    def _count(self, robot: str, key: str, att: Attachment) -> None:
        e = self.ledger.get((key, att.gid))
        gap = 0
        if e is None:
            if len(self.ledger) < 65_536:
                self.ledger[(key, att.gid)] = [att.seq + 1, 1, 0]
        else:
            gap = max(att.seq - e[0], 0)
            e[0], e[1], e[2] = max(e[0], att.seq + 1), e[1] + 1, e[2] + gap
        d = self.delivery.get(robot)
        if d is None:
            d = self.delivery[robot] = [0, 0]
        d[0] += 1
        if gap:
            if not d[1]:
                log.warning(
                    "robot %s: %d message(s) lost on %s (publisher %s: sequence number %d, expected %d); further "
                    "losses are only counted", robot, gap, key, att.gid.hex(), att.seq, att.seq - gap,
                )  # fmt: skip
            d[1] += gap

    def sample(self, key: str, payload: bytes, attachment: bytes | None, now_ns: int | None = None) -> list[tuple]:
        """The input messages one rmw_zenoh sample gives (see the class doc); never raises."""
        now_ns = time.time_ns() if now_ns is None else now_ns
        tk = parse_topic_key(key)
        hit = self._match(_chunks(tk.topic)) if tk is not None and tk.domain == self.domain else None
        if hit is None:
            return []
        role, namespace = hit
        att = unpack_attachment(attachment)
        robot = self.robot_of(tk.topic, namespace, att)
        if att is not None:
            self._count(robot, tk.topic, att)
        sent = att.source_ns if att is not None and att.source_ns > 0 else now_ns
        msgtype = tk.msgtype or tk.dds_type
        wanted = TRANSITION_TYPES if role == "transition" else (TF_TYPES if role == "static" else POSE_TYPES)
        if msgtype not in wanted:
            self.fault(robot, "wrong type", f"{tk.topic} is {msgtype}, not one of {', '.join(wanted)}")
            return []
        try:
            msg = cdr_decode(msgtype, payload)
            if role == "transition":
                return self._transition(robot, str(msg.data), sent, now_ns)
            return self._poses(robot, msgtype, msg, role == "static", sent, now_ns)
        except (ValueError, AttributeError, TypeError) as err:
            self.fault(robot, "bad cdr", f"{tk.topic}: {err}"[:200])
            return []

    def _poses(self, robot: str, msgtype: str, msg, static: bool, sent: int, now_ns: int) -> list[tuple]:
        if msgtype in TF_TYPES:
            tf = self._tf.get(robot)
            if tf is None:
                tf = self._tf[robot] = TfFollower(self.frame, self.base_frame)
            before = tf.skipped
            items = tf.add(msg.transforms, static=static, fallback_ns=sent)
            if tf.skipped > before:
                self.fault(robot, "tf chain unknown", tf.missing)
        else:
            items = []
            for h, p, q in pose_items(msgtype, msg, self.frame):
                t = stamp_ns(h.stamp)
                items.append((t if t > 0 else sent, (p.x, p.y, p.z), (q.x, q.y, q.z, q.w), str(h.frame_id)))
        out = []
        for t, xyz, quat, frame_id in items:
            pose = rec.Pose(t, tuple(map(float, xyz)), tuple(map(float, quat)), frame_id or "world")
            out.append((rec.key(robot, "pose"), rec.dumps(pose.to_json()), now_ns))
            self._clock[robot] = (t, sent)
        return out

    def _transition(self, robot: str, behavior: str, sent: int, now_ns: int) -> list[tuple]:
        clock = self._clock.get(robot)
        t = sent if clock is None else max(sent - (clock[1] - clock[0]), clock[0] + 1)
        return [(rec.key(robot, "transition"), rec.dumps(rec.Transition(t, behavior).to_json()), now_ns)]

    def subscribe(self, session: zenoh.Session, deliver: Callable[[str, bytes, int, bytes], None], lock=None) -> list:
        """Declare the liveliness subscriber (history: tokens alive now too) and one subscriber per
        topic (an advanced subscriber with history for ``/tf_static``, as rmw_zenoh subscribes to
        TRANSIENT_LOCAL topics); ``deliver(pag key, JSON, log time, 8-byte send time)`` gets every input message, with
        ``lock`` (a ``threading.Lock``) held: zenoh calls back from its own threads. Returns what to
        ``undeclare``, first a stop that makes callbacks still waiting for the lock give up (zenoh
        may run queued callbacks after ``undeclare``, while the caller holds the lock to finish)."""
        lock = lock if lock is not None else threading.Lock()
        stopped = threading.Event()

        def on_sample(s: zenoh.Sample) -> None:
            att = s.attachment.to_bytes() if s.attachment is not None else None
            a = unpack_attachment(att)
            while not lock.acquire(timeout=0.05):
                if stopped.is_set():
                    return
            try:
                for k, data, log_time in self.sample(str(s.key_expr), s.payload.to_bytes(), att):
                    sent = a.source_ns if a is not None and a.source_ns > 0 else log_time
                    deliver(k, data, log_time, sent.to_bytes(8, "little", signed=True))
            finally:
                lock.release()

        subs: list = [_Stop(stopped)]
        subs.append(session.liveliness().declare_subscriber(self.graph.selector, self.graph.on_sample, history=True))
        for reply in session.liveliness().get(self.graph.selector, timeout=1.0):  # publishers known before data
            if reply.ok is not None:
                self.graph.update(str(reply.ok.key_expr))
        static = topic_selector(self.domain, "/".join(self.static)) if self.static else None
        for k in self.selectors():
            if k == static:  # /tf_static is TRANSIENT_LOCAL: get what publishers cached before we came
                history = zext.HistoryConfig(detect_late_publishers=True, max_samples=100)
                subs.append(zext.declare_advanced_subscriber(session, k, on_sample, history=history))
            else:
                subs.append(session.declare_subscriber(k, on_sample))
        return subs


class _Stop:
    def __init__(self, event: threading.Event) -> None:
        self.event = event

    def undeclare(self) -> None:
        self.event.set()


# -- outputs: the grammar and annotations as ROS 2 topics ------------------------------------------------
class Ros2Outputs:
    """Publishes ``/<robot>/pag/<stream>`` as ``std_msgs/msg/String`` (the stream's JSON in ``data``)
    on rmw_zenoh's key, with its attachment (sequence number from 1, send time, GID), under the
    node ``/pagstream`` (token ``NN``) with one ``MP`` token per topic, so ROS 2 tools see them.
    Publishers are reliable, congestion control BLOCK, declared on first use."""

    STREAMS = ("grammar", "annotation")

    def __init__(self, session: zenoh.Session, domain: int = 0, node: str = "pagstream"):
        self.session, self.domain, self.node = session, int(domain), node
        self.zid = str(session.info.zid())
        self.node_entity = Entity(self.domain, self.zid, "0", "0", "NN", "/", "/", node)
        self._tokens = [session.liveliness().declare_token(self.node_entity.key)]
        self._pubs: dict[str, tuple[zenoh.Publisher, bytes, list[int]]] = {}
        self.sent = 0

    def topic(self, robot: str, stream: str) -> str:
        return f"/{robot}/pag/{stream}"

    def put(self, robot: str, stream: str, data: bytes) -> None:
        """One output message (the JSON bytes ``Analyzer`` emits); streams other than grammar and
        annotation are not published as ROS 2 topics."""
        if stream not in self.STREAMS:
            return
        topic = self.topic(robot, stream)
        entry = self._pubs.get(topic)
        if entry is None:
            entry = self._pubs[topic] = self._declare(topic)
        pub, gid, seq = entry
        seq[0] += 1
        payload = cdr_encode(STRING, typestore().types[STRING](data=data.decode()))
        pub.put(payload, attachment=pack_attachment(seq[0], time.time_ns(), gid))
        self.sent += 1

    def _declare(self, topic: str):
        eid = str(len(self._pubs) + 1)
        e = Entity(self.domain, self.zid, "0", eid, "MP", "/", "/", self.node, topic, dds_type(STRING))
        e = dataclasses.replace(e, type_hash=type_hash(STRING), qos=QOS)
        pub = self.session.declare_publisher(
            topic_key(self.domain, topic, STRING),
            congestion_control=zenoh.CongestionControl.BLOCK,
            reliability=zenoh.Reliability.RELIABLE,
        )
        self._tokens.append(self.session.liveliness().declare_token(e.key))
        return pub, e.gid, [0]

    def close(self) -> None:
        for pub, _, _ in self._pubs.values():
            pub.undeclare()
        for t in self._tokens:
            t.undeclare()
        self._pubs.clear()
        self._tokens.clear()


# -- a ROS 2 MCAP bag of what is seen --------------------------------------------------------------------
QOS_YAML = (
    "- history: 1\n  depth: 10\n  reliability: 1\n  durability: 2\n"
    "  deadline:\n    sec: 9223372036\n    nsec: 854775807\n"
    "  lifespan:\n    sec: 9223372036\n    nsec: 854775807\n"
    "  liveliness: 1\n  liveliness_lease_duration:\n    sec: 9223372036\n    nsec: 854775807\n"
    "  avoid_ros_namespace_conventions: false\n"
)
"""``offered_qos_profiles`` of every channel (what rosbag2 writes for a reliable, volatile, keep-last-10 topic)."""


class Ros2BagWriter:
    """rmw_zenoh samples to a ROS 2 MCAP bag: profile ``ros2``, one ``ros2msg`` schema per type (its
    message definition from rosbags), CDR messages as they arrived (log time: receive time; publish
    time: the attachment's send time), channel metadata ``offered_qos_profiles`` and
    ``topic_type_hash`` as rosbag2's MCAP storage writes them. A type rosbags does not know has no
    message definition: its samples are counted in ``skipped`` and not written. Crash safety and a
    full disk are ``McapRecordWriter``'s (chunks closed by ``flush``)."""

    def __init__(self, path: str | os.PathLike, domain: int = 0):
        from .mcap_io import McapRecordWriter

        self.domain = int(domain)
        self.w = McapRecordWriter(path, chunk_size=4 * 1024 * 1024, profile="ros2")
        self.skipped: dict[str, int] = {}

    @property
    def counts(self) -> dict[str, int]:
        return dict(self.w.counts)

    def write(self, key: str, payload: bytes, attachment: bytes | None, log_time: int) -> bool:
        tk = parse_topic_key(key)
        msgtype = tk.msgtype if tk is not None and tk.domain == self.domain else None
        if msgtype is None or msgtype not in typestore().types:
            what = tk.dds_type if tk is not None else key[:120]
            if what not in self.skipped:
                log.warning("%s: no ROS 2 message definition for %s; its samples are not written", self.w.path, what)
            self.skipped[what] = self.skipped.get(what, 0) + 1
            return False
        att = unpack_attachment(attachment)
        meta = {"offered_qos_profiles": QOS_YAML, "topic_type_hash": tk.type_hash}
        definition = typestore().generate_msgdef(msgtype, ros_version=2)[0]
        sent = att.source_ns if att is not None and att.source_ns > 0 else log_time
        self.w.write_cdr(tk.topic, msgtype, definition, payload, log_time, sent, meta)
        return True

    def flush(self) -> None:
        self.w.flush()

    def close(self) -> None:
        self.w.close()
        for what, n in self.skipped.items():
            log.warning("%s: %d sample(s) of %s not written (no message definition)", self.w.path, n, what)
