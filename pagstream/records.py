"""One record type per message stream: its JSON schema, its builder (``to_json``) and its parser
(``from_json``) side by side, so the three cannot drift apart (a round-trip test checks every one).

The same JSON payloads travel on zenoh (UTF-8 bytes) and in MCAP (``message_encoding = "json"``).
Timestamps are ``{"sec": int, "nsec": int}`` on the wire and integer nanoseconds inside (at most
int64). Parsers raise ``DecodeError`` saying which field was wrong; non-finite coordinates are kept
(the encoder drops and counts them). Key and topic names: ``pag/<robot>/<stream>``.
"""

from __future__ import annotations

import json
import math
import re
import struct
import textwrap
from dataclasses import dataclass, field
from typing import Annotated, Any, ClassVar

import msgspec
import numpy as np
import orjson

from .errors import DecodeError

__all__ = [
    "Pose",
    "PoseBatch",
    "Transition",
    "Wrench",
    "Outcome",
    "Symbol",
    "Annotation",
    "Log",
    "RECORDS",
    "INPUT_STREAMS",
    "OUTPUT_STREAMS",
    "ROBOT_RE",
    "MAX_ROBOT_NAME",
    "MAX_BATCH",
    "robot_name",
    "schema_name",
    "stamp",
    "ns_from_stamp",
    "loads",
    "dumps",
    "parse",
    "key",
    "topic",
    "split_topic",
]

ROBOT_RE = re.compile(r"^[A-Za-z0-9_-]{1,64}\Z")  # \Z: "$" would take a final newline
MAX_ROBOT_NAME = 64
"""Longest robot name, characters: names come from the network and key every per-robot state."""
MAX_BATCH = 10_000
"""Most poses in one ``pag.PoseBatch`` message."""
INT64_MAX = 2**63 - 1
_NOT_NAME = re.compile(r"[^A-Za-z0-9_-]")
LOG_LEVELS = {"DEBUG": 1, "INFO": 2, "WARNING": 3, "ERROR": 4}


# -- names -------------------------------------------------------------------------------------
def robot_name(text: str) -> str:
    """A valid robot (or entity) name from any text: other characters become ``_``, cut to 64."""
    return _NOT_NAME.sub("_", str(text))[:MAX_ROBOT_NAME] or "_"


def topic(robot: str, stream: str) -> str:
    """MCAP topic of a robot's stream: ``/pag/<robot>/<stream>``."""
    return f"/pag/{robot}/{stream}"


def key(robot: str, stream: str) -> str:
    """Zenoh key expression of a robot's stream: ``pag/<robot>/<stream>``."""
    return f"pag/{robot}/{stream}"


def split_topic(name: str) -> tuple[str, str]:
    """``(robot, stream)`` from a topic or key such as ``/pag/r1/pose``; DecodeError otherwise."""
    if type(name) is not str:
        raise DecodeError(f"{name!r:.80} is not a pagstream stream name (not text)")
    parts = name.strip("/").split("/")
    if len(parts) != 3 or parts[0] != "pag" or not ROBOT_RE.match(parts[1]):
        raise DecodeError(
            f"{name[:80]!r} is not a pagstream stream name (pag/<robot>/<stream>, robot 1-64 of A-Za-z0-9_-)"
        )
    return parts[1], parts[2]


# -- values ------------------------------------------------------------------------------------
def stamp(ns: int) -> dict[str, int]:
    """``{"sec", "nsec"}`` from integer nanoseconds (>= 0)."""
    ns = int(ns)
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def ns_from_stamp(d: Any) -> int:
    """Integer nanoseconds from a ``{"sec", "nsec"}`` mapping; DecodeError if malformed or beyond int64."""
    if type(d) is not dict:
        raise DecodeError("timestamp must be an object with sec and nsec")
    sec, nsec = d.get("sec"), d.get("nsec")
    if type(sec) is not int or type(nsec) is not int:
        raise DecodeError("timestamp.sec and timestamp.nsec must be integers")
    if sec < 0 or not 0 <= nsec < 1_000_000_000:
        raise DecodeError(f"timestamp out of range: sec={sec}, nsec={nsec}")
    ns = sec * 1_000_000_000 + nsec
    if ns > INT64_MAX:
        raise DecodeError(f"timestamp beyond int64 nanoseconds: sec={sec}")
    return ns


def dumps(payload: dict[str, Any]) -> bytes:
    """Compact UTF-8 JSON bytes (NaN is not valid JSON and is refused: ValueError)."""
    try:
        out = orjson.dumps(payload)
    except TypeError:  # what orjson does not take (e.g. ints beyond 64 bits): the standard library
        out = None
    if out is None or b"null" in out:  # orjson writes NaN and inf as null: let json say which it is
        return json.dumps(payload, separators=(",", ":"), allow_nan=False).encode()
    return out


def _parse_int(text: str) -> int:
    """A JSON integer, refused past float range (|v| >= 2**1024), where every field that takes a
    number would overflow converting it (an ``OverflowError``, not a DecodeError, before)."""
    v = int(text)
    if abs(v) >= 1 << 1024:
        raise DecodeError(f"a number of {len(text.lstrip('-'))} digits is beyond float range")
    return v


def loads(data: bytes | bytearray | memoryview | str) -> dict[str, Any]:
    """A JSON object from bytes; DecodeError for anything else.

    ``NaN``/``Infinity`` tokens (not JSON, but what some robot code writes) are accepted, so a
    non-finite coordinate reaches the encoder, which drops and counts it."""
    try:
        obj = orjson.loads(data)
    except orjson.JSONDecodeError:
        try:
            obj = json.loads(bytes(data) if not isinstance(data, str) else data, parse_int=_parse_int)
        except DecodeError:
            raise
        except (ValueError, UnicodeDecodeError, RecursionError) as err:
            raise DecodeError(f"not JSON: {textwrap.shorten(str(err), 100, placeholder=' ...')}") from None
    if type(obj) is not dict:
        raise DecodeError(f"expected a JSON object, got {type(obj).__name__}")
    return obj


_NUMBER = (float, int)


def _obj(data: Any) -> dict[str, Any]:
    return data if type(data) is dict else loads(data)


def _vec(d: Any, name: str, axes: str = "xyz") -> tuple[float, ...]:
    if type(d) is not dict:
        raise DecodeError(f"{name} must be an object")
    vals = [d.get(a) for a in axes]
    for a, v in zip(axes, vals, strict=True):
        if type(v) not in _NUMBER:
            raise DecodeError(f"{name}.{a} must be a number")
    return tuple(float(v) for v in vals)


WRENCH_LIMIT = 1e9
"""Largest wrench component accepted, N or N m: far beyond any wrist sensor, and small enough that
sums over any run stay finite. A value beyond it, or not finite, makes the message invalid."""


def _wrench_vec(d: Any, name: str) -> tuple[float, ...]:
    vals = _vec(d, name)
    for a, v in zip("xyz", vals, strict=True):
        if not -WRENCH_LIMIT <= v <= WRENCH_LIMIT:
            raise DecodeError(f"{name}.{a} must be a finite number within ±{WRENCH_LIMIT:g}, not {v:g}")
    return vals


def _str(d: dict, name: str, *, empty: bool = True) -> str:
    v = d.get(name)
    if type(v) is not str or (not empty and not v):
        raise DecodeError(f"{name} must be a {'' if empty else 'non-empty '}string")
    return v


def _int(d: dict, name: str) -> int:
    v = d.get(name)
    if type(v) is not int:
        raise DecodeError(f"{name} must be an integer")
    return v


def _finite(d: dict, name: str) -> float:
    v = d.get(name)
    if type(v) not in _NUMBER or not math.isfinite(v):
        raise DecodeError(f"{name} must be a finite number")
    return float(v)


def _enum(d: dict, name: str, allowed: tuple) -> Any:
    v = d.get(name)
    if v not in allowed or type(v) is bool:
        raise DecodeError(f"{name} must be one of {', '.join(map(repr, allowed))}, not {str(v)[:40]!r}")
    return v


_NUM = {"type": "number"}
_INT = {"type": "integer"}
_STR = {"type": "string"}
_TIME = {
    "type": "object",
    "title": "time",
    "properties": {"sec": {"type": "integer", "minimum": 0}, "nsec": {"type": "integer", "minimum": 0}},
    "required": ["sec", "nsec"],
}
_VEC3 = {"type": "object", "properties": {k: _NUM for k in "xyz"}, "required": list("xyz")}


def _schema(title: str, description: str, properties: dict, required: list[str]) -> dict[str, Any]:
    return {
        "title": title,
        "description": description,
        "type": "object",
        "properties": properties,
        "required": required,
    }


# -- typed wire decoding (the well-formed case of the hot streams) ------------------------------
_MAX_SEC = 9_000_000_000  # the typed path's bound; later seconds take the full check (int64 ns)


class _Stamp(msgspec.Struct, gc=False):
    """A timestamp the typed path takes: anything out of these bounds is a ValidationError, which
    sends the message to the full check (``from_json``), as any other surprise does."""

    sec: Annotated[int, msgspec.Meta(ge=0, lt=_MAX_SEC)]
    nsec: Annotated[int, msgspec.Meta(ge=0, lt=1_000_000_000)]


class _Vec3(msgspec.Struct, gc=False):
    x: float
    y: float
    z: float


class _Quat(msgspec.Struct, gc=False):
    x: float
    y: float
    z: float
    w: float


class _PoseBody(msgspec.Struct, gc=False):
    position: _Vec3
    orientation: _Quat


class _PoseMsg(msgspec.Struct, gc=False):
    timestamp: _Stamp
    pose: _PoseBody
    frame_id: str = ""


_Wrenchy = Annotated[float, msgspec.Meta(ge=-WRENCH_LIMIT, le=WRENCH_LIMIT)]


class _WrenchVec3(msgspec.Struct, gc=False):
    x: _Wrenchy
    y: _Wrenchy
    z: _Wrenchy


class _WrenchMsg(msgspec.Struct, gc=False):
    timestamp: _Stamp
    force: _WrenchVec3
    torque: _WrenchVec3


class _BatchMsg(msgspec.Struct, gc=False):
    timestamps: list[_Stamp]
    positions: list[tuple[float, float, float]]
    orientations: list[tuple[float, float, float, float]] | None = None
    frame_id: str = ""


_DECODE_POSE = msgspec.json.Decoder(_PoseMsg).decode
_DECODE_WRENCH = msgspec.json.Decoder(_WrenchMsg).decode
_DECODE_BATCH = msgspec.json.Decoder(_BatchMsg).decode
_WIRE_ERRORS = (msgspec.DecodeError, msgspec.ValidationError)

POSE_ROW = struct.Struct("<q7d")
"""A pose packed as one row (64 bytes): t (int ns), x y z (m), quaternion x y z w; the pipeline hands
the kind tracker its bursts so, and ``KindFeatures.push_block`` reads these rows."""


# -- records -----------------------------------------------------------------------------------
@dataclass(slots=True)
class Pose:
    """End-effector pose: position in metres, orientation a unit quaternion (x, y, z, w)."""

    STREAM: ClassVar[str] = "pose"
    SCHEMA_NAME: ClassVar[str] = "foxglove.PoseInFrame"
    SCHEMA: ClassVar[dict | None] = None  # Foxglove's published schema, vendored with the MCAP adapter

    t_ns: int
    xyz: tuple[float, float, float]
    quat: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)
    frame_id: str = "world"

    def to_json(self) -> dict[str, Any]:
        x, y, z = (float(v) for v in self.xyz)
        qx, qy, qz, qw = (float(v) for v in self.quat)
        return {
            "timestamp": stamp(self.t_ns),
            "frame_id": self.frame_id,
            "pose": {"position": {"x": x, "y": y, "z": z}, "orientation": {"x": qx, "y": qy, "z": qz, "w": qw}},
        }

    @classmethod
    def from_json(cls, data: Any) -> Pose:
        d = _obj(data)
        try:  # the well-formed case in one pass; anything unusual takes the checks below
            ts, pose, frame = d["timestamp"], d["pose"], d.get("frame_id", "")
            sec, nsec = ts["sec"], ts["nsec"]
            p, q = pose["position"], pose["orientation"]
            x, y, z, qx, qy, qz, qw = p["x"], p["y"], p["z"], q["x"], q["y"], q["z"], q["w"]
            if (
                type(sec) is int
                and type(nsec) is int
                and 0 <= sec < 9_000_000_000
                and 0 <= nsec < 1_000_000_000
                and type(frame) is str
                and type(x) is float
                and type(y) is float
                and type(z) is float
                and type(qx) is float
                and type(qy) is float
                and type(qz) is float
                and type(qw) is float
            ):
                return cls(sec * 1_000_000_000 + nsec, (x, y, z), (qx, qy, qz, qw), frame)
        except (KeyError, TypeError):
            pass
        t = ns_from_stamp(d.get("timestamp"))
        pose = d.get("pose")
        if type(pose) is not dict:
            raise DecodeError("pose must be an object with position and orientation")
        xyz = _vec(pose.get("position"), "pose.position")
        ori = pose.get("orientation")
        quat = (0.0, 0.0, 0.0, 1.0) if ori is None else _vec(ori, "pose.orientation", "xyzw")
        frame = d.get("frame_id", "")
        if type(frame) is not str:
            raise DecodeError("frame_id must be a string")
        return cls(t, xyz, quat, frame)  # type: ignore[arg-type]

    @classmethod
    def from_bytes(cls, data: bytes) -> Pose:
        """``from_json(loads(data))`` (the same record, the same DecodeError), ~2x faster for a
        well-formed message: typed decoding (msgspec) without the intermediate dicts; anything
        unusual (NaN tokens, ints beyond 64 bits, a missing orientation) takes ``from_json``."""
        try:
            m = _DECODE_POSE(data)
        except _WIRE_ERRORS:
            return cls.from_json(loads(data))
        ts, p, q = m.timestamp, m.pose.position, m.pose.orientation
        return cls(ts.sec * 1_000_000_000 + ts.nsec, (p.x, p.y, p.z), (q.x, q.y, q.z, q.w), m.frame_id)


def _rows(v: Any, width: int, name: str, n: int) -> np.ndarray:
    if type(v) is not list or len(v) != n:
        raise DecodeError(f"{name} must be a list of {n} (one per timestamp)")
    try:
        a = np.array(v)
    except (ValueError, TypeError, RecursionError):
        a = None
    if a is None or a.shape != (n, width) or a.dtype.kind not in "if":
        raise DecodeError(f"{name} must hold lists of {width} numbers")
    return a.astype(np.float64, copy=False)


@dataclass(slots=True, eq=False)
class PoseBatch:
    """Consecutive poses of one robot in one message: times int ns (n,), positions m (n, 3),
    quaternions (n, 4); for links where one message per pose costs too much."""

    STREAM: ClassVar[str] = "poses"
    SCHEMA_NAME: ClassVar[str] = "pag.PoseBatch"
    SCHEMA: ClassVar[dict | None] = _schema(
        "pag.PoseBatch",
        "Consecutive poses of one robot in one message: the fields of that many PoseInFrame messages, as "
        "arrays (positions in m, orientations as unit quaternions x, y, z, w)",
        {
            "frame_id": _STR,
            "timestamps": {"type": "array", "items": _TIME, "minItems": 1, "maxItems": MAX_BATCH},
            "positions": {"type": "array", "items": {"type": "array", "items": _NUM, "minItems": 3, "maxItems": 3}},
            "orientations": {"type": "array", "items": {"type": "array", "items": _NUM, "minItems": 4, "maxItems": 4}},
        },
        ["timestamps", "positions"],
    )

    t_ns: np.ndarray
    xyz: np.ndarray
    quat: np.ndarray | None = None
    frame_id: str = "world"

    def __post_init__(self) -> None:
        self.t_ns = np.asarray(self.t_ns, dtype=np.int64).reshape(-1)
        self.xyz = np.asarray(self.xyz, dtype=np.float64).reshape(-1, 3)
        n = self.t_ns.shape[0]
        self.quat = np.tile([0.0, 0.0, 0.0, 1.0], (n, 1)) if self.quat is None else np.asarray(self.quat, float)

    def __len__(self) -> int:
        return int(self.t_ns.shape[0])

    def __eq__(self, other: object) -> bool:
        return (
            type(other) is PoseBatch
            and self.frame_id == other.frame_id
            and all(np.array_equal(getattr(self, f), getattr(other, f)) for f in ("t_ns", "xyz", "quat"))
        )

    def poses(self) -> list[Pose]:
        """The batch as single poses."""
        return [
            Pose(int(t), tuple(p), tuple(q), self.frame_id)  # type: ignore[arg-type]
            for t, p, q in zip(self.t_ns.tolist(), self.xyz.tolist(), self.quat.tolist(), strict=True)
        ]

    def to_json(self) -> dict[str, Any]:
        return {
            "frame_id": self.frame_id,
            "timestamps": [stamp(t) for t in self.t_ns.tolist()],
            "positions": self.xyz.tolist(),
            "orientations": self.quat.tolist(),
        }

    @classmethod
    def from_json(cls, data: Any) -> PoseBatch:
        d = _obj(data)
        stamps = d.get("timestamps")
        if type(stamps) is not list or not 0 < len(stamps) <= MAX_BATCH:
            raise DecodeError(f"timestamps must be a list of 1 to {MAX_BATCH} {{sec, nsec}} objects")
        n = len(stamps)
        t = np.array([ns_from_stamp(s) for s in stamps], dtype=np.int64)
        xyz = _rows(d.get("positions"), 3, "positions", n)
        ori = d.get("orientations")
        quat = None if ori is None else _rows(ori, 4, "orientations", n)
        frame = d.get("frame_id", "")
        if type(frame) is not str:
            raise DecodeError("frame_id must be a string")
        return cls(t, xyz, quat, frame)

    @classmethod
    def from_bytes(cls, data: bytes) -> PoseBatch:
        """``from_json(loads(data))`` (the same record, the same DecodeError), typed decoding for a
        well-formed message (see ``Pose.from_bytes``): no intermediate dicts, one array per field."""
        try:
            m = _DECODE_BATCH(data)
        except _WIRE_ERRORS:
            return cls.from_json(loads(data))
        stamps, ori = m.timestamps, m.orientations
        n = len(stamps)
        if not (0 < n <= MAX_BATCH and len(m.positions) == n and (ori is None or len(ori) == n)):
            return cls.from_json(loads(data))
        t = np.array([s.sec * 1_000_000_000 + s.nsec for s in stamps], np.int64)
        quat = None if ori is None else np.array(ori, np.float64)
        return cls(t, np.array(m.positions, np.float64), quat, m.frame_id)


@dataclass(slots=True)
class Transition:
    """The behavior that starts at ``t_ns``: any non-empty name (the task's own)."""

    STREAM: ClassVar[str] = "transition"
    SCHEMA_NAME: ClassVar[str] = "pag.Transition"
    SCHEMA: ClassVar[dict | None] = _schema(
        "pag.Transition",
        "The behavior that starts at timestamp",
        {"timestamp": _TIME, "behavior": {"type": "string", "minLength": 1}},
        ["timestamp", "behavior"],
    )

    t_ns: int
    behavior: str

    def to_json(self) -> dict[str, Any]:
        return {"timestamp": stamp(self.t_ns), "behavior": str(self.behavior)}

    @classmethod
    def from_json(cls, data: Any) -> Transition:
        d = _obj(data)
        b = _str(d, "behavior", empty=False)
        return cls(ns_from_stamp(d.get("timestamp")), b)


@dataclass(slots=True)
class Wrench:
    """Wrist force (N) and torque (N m)."""

    STREAM: ClassVar[str] = "wrench"
    SCHEMA_NAME: ClassVar[str] = "pag.Wrench"
    SCHEMA: ClassVar[dict | None] = _schema(
        "pag.Wrench",
        "Wrist force (N) and torque (N m)",
        {"timestamp": _TIME, "force": _VEC3, "torque": _VEC3},
        ["timestamp", "force", "torque"],
    )

    t_ns: int
    force: tuple[float, float, float]
    torque: tuple[float, float, float]

    def to_json(self) -> dict[str, Any]:
        fx, fy, fz = (float(v) for v in self.force)
        mx, my, mz = (float(v) for v in self.torque)
        return {
            "timestamp": stamp(self.t_ns),
            "force": {"x": fx, "y": fy, "z": fz},
            "torque": {"x": mx, "y": my, "z": mz},
        }

    @classmethod
    def from_json(cls, data: Any) -> Wrench:
        d = _obj(data)
        try:  # the well-formed case in one pass
            ts, f, m = d["timestamp"], d["force"], d["torque"]
            sec, nsec = ts["sec"], ts["nsec"]
            fx, fy, fz, mx, my, mz = f["x"], f["y"], f["z"], m["x"], m["y"], m["z"]
            w = WRENCH_LIMIT
            if (
                type(sec) is int
                and type(nsec) is int
                and 0 <= sec < 9_000_000_000
                and 0 <= nsec < 1_000_000_000
                and type(fx) is float
                and type(fy) is float
                and type(fz) is float
                and type(mx) is float
                and type(my) is float
                and type(mz) is float
                and -w <= fx <= w
                and -w <= fy <= w
                and -w <= fz <= w
                and -w <= mx <= w
                and -w <= my <= w
                and -w <= mz <= w
            ):
                return cls(sec * 1_000_000_000 + nsec, (fx, fy, fz), (mx, my, mz))
        except (KeyError, TypeError):
            pass
        t = ns_from_stamp(d.get("timestamp"))
        return cls(t, _wrench_vec(d.get("force"), "force"), _wrench_vec(d.get("torque"), "torque"))  # type: ignore[arg-type]

    @classmethod
    def from_bytes(cls, data: bytes) -> Wrench:
        """``from_json(loads(data))`` (the same record, the same DecodeError), typed decoding for
        a well-formed message (see ``Pose.from_bytes``)."""
        try:
            m = _DECODE_WRENCH(data)
        except _WIRE_ERRORS:
            return cls.from_json(loads(data))
        ts, f, t = m.timestamp, m.force, m.torque
        return cls(ts.sec * 1_000_000_000 + ts.nsec, (f.x, f.y, f.z), (t.x, t.y, t.z))

    @staticmethod
    def check_bytes(data: bytes) -> bool:
        """Whether ``from_bytes(data)`` gives a record by its typed path, without making the record:
        True for a well-formed wrench (what a consumer that only counts wrenches needs to know);
        False when only ``from_bytes`` can say (it may still accept: NaN tokens, ints beyond 64 bits)."""
        try:
            _DECODE_WRENCH(data)
        except _WIRE_ERRORS:
            return False
        return True


@dataclass(slots=True)
class Outcome:
    """Ground-truth outcome of a run, when known; ``kind`` names how it failed (any label)."""

    STREAM: ClassVar[str] = "outcome"
    SCHEMA_NAME: ClassVar[str] = "pag.Outcome"
    OUTCOMES: ClassVar[tuple[str, str]] = ("success", "failure")
    SCHEMA: ClassVar[dict | None] = _schema(
        "pag.Outcome",
        "Ground-truth task outcome, when known",
        {"timestamp": _TIME, "outcome": {"enum": ["success", "failure"]}, "kind": _STR},
        ["timestamp", "outcome"],
    )

    t_ns: int
    outcome: str
    kind: str | None = None

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {"timestamp": stamp(self.t_ns), "outcome": self.outcome}
        if self.kind:
            out["kind"] = self.kind
        return out

    @classmethod
    def from_json(cls, data: Any) -> Outcome:
        d = _obj(data)
        o = _enum(d, "outcome", cls.OUTCOMES)
        kind = d.get("kind")
        if kind is not None and type(kind) is not str:
            raise DecodeError("kind must be a string")
        return cls(ns_from_stamp(d.get("timestamp")), o, kind or None)


@dataclass(slots=True)
class Symbol:
    """One action-grammar symbol, at the time of the sample that completed it."""

    STREAM: ClassVar[str] = "grammar"
    SCHEMA_NAME: ClassVar[str] = "pag.Symbol"
    ENCODERS: ClassVar[tuple[str, str]] = ("FF", "AFF")
    BASES: ClassVar[tuple[int, int, int]] = (7, 19, 91)
    SCHEMA: ClassVar[dict | None] = _schema(
        "pag.Symbol",
        "One action-grammar symbol, at the time of the sample that completed it",
        {
            "timestamp": _TIME,
            "index": {"type": "integer", "minimum": 0},
            "symbol": {"type": "integer", "minimum": 0},
            "encoder": {"enum": ["FF", "AFF"]},
            "base": {"enum": [7, 19, 91]},
        },
        ["timestamp", "index", "symbol", "encoder", "base"],
    )

    t_ns: int
    index: int
    symbol: int
    encoder: str
    base: int

    def to_json(self) -> dict[str, Any]:
        return {
            "timestamp": stamp(self.t_ns),
            "index": int(self.index),
            "symbol": int(self.symbol),
            "encoder": self.encoder,
            "base": int(self.base),
        }

    @classmethod
    def from_json(cls, data: Any) -> Symbol:
        d = _obj(data)
        index, symbol = _int(d, "index"), _int(d, "symbol")
        base = _enum(d, "base", cls.BASES)
        if index < 0 or not 0 <= symbol < base:
            raise DecodeError(f"index must be >= 0 and symbol in 0..{base - 1}")
        return cls(ns_from_stamp(d.get("timestamp")), index, symbol, _enum(d, "encoder", cls.ENCODERS), base)


@dataclass(slots=True)
class Annotation:
    """What the rolling classifier says after a symbol: the current behavior with a probability per
    behavior, and the outcome with P(failure); ``final`` marks the whole-run call at a run's end;
    ``resumed`` marks a run that an analyzer group member took over mid-run (its classifier saw only
    the part of the run since then).
    From first contact on (with a kind model), ``kind`` is the failure kind the run is heading for
    and ``kind_scores`` a score per signed axis (P(+) - P(-)) or per kind; both are absent from the
    JSON before that, so older readers and writers are unaffected."""

    STREAM: ClassVar[str] = "annotation"
    SCHEMA_NAME: ClassVar[str] = "pag.Annotation"
    SCHEMA: ClassVar[dict | None] = _schema(
        "pag.Annotation",
        "The rolling classifier's current behavior and outcome",
        {
            "timestamp": _TIME,
            "behavior": _STR,
            "behavior_scores": {"type": "object", "additionalProperties": _NUM},
            "outcome": _STR,
            "outcome_score": _NUM,
            "final": {"type": "boolean"},
            "resumed": {"type": "boolean"},
            "kind": _STR,
            "kind_scores": {"type": "object", "additionalProperties": _NUM},
        },
        ["timestamp", "behavior", "behavior_scores", "outcome", "outcome_score"],
    )

    t_ns: int
    behavior: str
    behavior_scores: dict[str, float] = field(default_factory=dict)
    outcome: str = ""
    outcome_score: float = 0.0
    final: bool = False
    resumed: bool = False
    kind: str = ""
    kind_scores: dict[str, float] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        out = {
            "timestamp": stamp(self.t_ns),
            "behavior": self.behavior,
            "behavior_scores": {k: float(v) for k, v in self.behavior_scores.items()},
            "outcome": self.outcome,
            "outcome_score": float(self.outcome_score),
        }
        if self.final:
            out["final"] = True
        if self.resumed:
            out["resumed"] = True
        if self.kind:
            out["kind"] = self.kind
            out["kind_scores"] = {k: float(v) for k, v in self.kind_scores.items()}
        return out

    @classmethod
    def from_json(cls, data: Any) -> Annotation:
        d = _obj(data)
        scores = d.get("behavior_scores")
        if type(scores) is not dict or not all(type(v) in _NUMBER for v in scores.values()):
            raise DecodeError("behavior_scores must map names to numbers")
        final = d.get("final", False)
        resumed = d.get("resumed", False)
        if type(final) is not bool or type(resumed) is not bool:
            raise DecodeError("final and resumed must be true or false")
        kind, kind_scores = d.get("kind", ""), d.get("kind_scores", {})
        if type(kind) is not str:
            raise DecodeError("kind must be a string")
        if type(kind_scores) is not dict or not all(
            type(v) in _NUMBER and math.isfinite(v) for v in kind_scores.values()
        ):
            raise DecodeError("kind_scores must map names to finite numbers")
        return cls(
            ns_from_stamp(d.get("timestamp")),
            _str(d, "behavior"),
            {k: float(v) for k, v in scores.items()},
            _str(d, "outcome"),
            _finite(d, "outcome_score"),
            final,
            resumed,
            kind,
            {k: float(v) for k, v in kind_scores.items()},
        )


@dataclass(slots=True)
class Log:
    """A human-readable line (``foxglove.Log``), so Foxglove's log panel shows the grammar and calls."""

    STREAM: ClassVar[str] = "log"
    SCHEMA_NAME: ClassVar[str] = "foxglove.Log"
    SCHEMA: ClassVar[dict | None] = None  # Foxglove's published schema, vendored with the MCAP adapter
    LEVELS: ClassVar[dict[str, int]] = LOG_LEVELS

    t_ns: int
    message: str
    level: str = "INFO"
    name: str = "pagstream"

    def to_json(self) -> dict[str, Any]:
        return {
            "timestamp": stamp(self.t_ns),
            "level": LOG_LEVELS[self.level],
            "message": self.message,
            "name": self.name,
            "file": "",
            "line": 0,
        }

    @classmethod
    def from_json(cls, data: Any) -> Log:
        d = _obj(data)
        level = _enum(d, "level", tuple(LOG_LEVELS.values()))
        names = {v: k for k, v in LOG_LEVELS.items()}
        return cls(ns_from_stamp(d.get("timestamp")), _str(d, "message"), names[level], _str(d, "name"))


RECORDS: dict[str, type] = {
    r.STREAM: r for r in (Pose, PoseBatch, Transition, Wrench, Outcome, Symbol, Annotation, Log)
}
"""Stream name -> record type."""
INPUT_STREAMS = ("pose", "poses", "transition", "wrench", "outcome")
"""What robots publish."""
OUTPUT_STREAMS = ("grammar", "annotation", "log")
"""What the analyzer publishes."""


def schema_name(stream: str) -> str:
    """Schema name of a stream (``pag.Raw`` for streams pagstream does not know)."""
    rec = RECORDS.get(stream)
    return rec.SCHEMA_NAME if rec is not None else "pag.Raw"


def parse(stream: str, data: Any):
    """The record of ``stream`` from a payload (bytes or an already-parsed object)."""
    rec = RECORDS.get(stream)
    if rec is None:
        raise DecodeError(f"unknown stream {stream[:40]!r}")
    return rec.from_json(data)
