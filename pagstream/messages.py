"""The JSON payloads of the design's streams: builders, parsers and JSON schemas.

The same payloads travel on zenoh (UTF-8 bytes) and in MCAP (``message_encoding = "json"``).
Timestamps are ``{"sec": int, "nsec": int}``; inside pagstream they are integer nanoseconds.
Parsers raise ``DecodeError`` with a message saying which field was wrong.
"""

from __future__ import annotations

import json
import math
import re
from typing import Any, NamedTuple

import numpy as np
import orjson

from .errors import DecodeError

__all__ = [
    "BEHAVIORS",
    "INPUT_STREAMS",
    "OUTPUT_STREAMS",
    "SCHEMAS",
    "STREAMS",
    "ROBOT_RE",
    "stamp",
    "ns_from_stamp",
    "pose_payload",
    "pose_batch_payload",
    "transition_payload",
    "wrench_payload",
    "outcome_payload",
    "symbol_payload",
    "annotation_payload",
    "log_payload",
    "parse_pose",
    "parse_pose_batch",
    "parse_transition",
    "parse_wrench",
    "parse_outcome",
    "parse_symbol",
    "parse_annotation",
    "loads",
    "dumps",
    "topic",
    "key",
    "split_topic",
]

BEHAVIORS = ("approach", "rotation", "insertion", "mating")
ROBOT_RE = re.compile(r"^[A-Za-z0-9_-]+$")

# stream name -> schema name
STREAMS = {
    "pose": "foxglove.PoseInFrame",
    "poses": "pag.PoseBatch",
    "transition": "pag.Transition",
    "wrench": "pag.Wrench",
    "outcome": "pag.Outcome",
    "grammar": "pag.Symbol",
    "annotation": "pag.Annotation",
    "log": "foxglove.Log",
}
INPUT_STREAMS = ("pose", "poses", "transition", "wrench", "outcome")  # what robots publish
MAX_BATCH = 10_000  # poses in one pag.PoseBatch message
OUTPUT_STREAMS = ("grammar", "annotation", "log")  # what the analyzer publishes
LOG_LEVELS = {"DEBUG": 1, "INFO": 2, "WARNING": 3, "ERROR": 4}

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

SCHEMAS: dict[str, dict[str, Any]] = {
    "foxglove.PoseInFrame": {
        "title": "foxglove.PoseInFrame",
        "description": "A timestamped pose for an object in a reference frame",
        "type": "object",
        "properties": {
            "timestamp": _TIME,
            "frame_id": _STR,
            "pose": {
                "type": "object",
                "properties": {
                    "position": _VEC3,
                    "orientation": {"type": "object", "properties": {k: _NUM for k in "xyzw"}},
                },
            },
        },
    },
    "pag.PoseBatch": {
        "title": "pag.PoseBatch",
        "description": "Consecutive poses of one robot in one message: the fields of that many PoseInFrame "
        "messages, as arrays (positions in m, orientations as unit quaternions x, y, z, w)",
        "type": "object",
        "properties": {
            "frame_id": _STR,
            "timestamps": {"type": "array", "items": _TIME},
            "positions": {"type": "array", "items": {"type": "array", "items": _NUM, "minItems": 3, "maxItems": 3}},
            "orientations": {"type": "array", "items": {"type": "array", "items": _NUM, "minItems": 4, "maxItems": 4}},
        },
        "required": ["timestamps", "positions"],
    },
    "pag.Transition": {
        "title": "pag.Transition",
        "description": "The behavior that starts at timestamp",
        "type": "object",
        "properties": {"timestamp": _TIME, "behavior": _STR},
        "required": ["timestamp", "behavior"],
    },
    "pag.Wrench": {
        "title": "pag.Wrench",
        "description": "Wrist force (N) and torque (N m)",
        "type": "object",
        "properties": {"timestamp": _TIME, "force": _VEC3, "torque": _VEC3},
        "required": ["timestamp", "force", "torque"],
    },
    "pag.Outcome": {
        "title": "pag.Outcome",
        "description": "Ground-truth task outcome, when known",
        "type": "object",
        "properties": {"timestamp": _TIME, "outcome": {"enum": ["success", "failure"]}, "kind": _STR},
        "required": ["timestamp", "outcome"],
    },
    "pag.Symbol": {
        "title": "pag.Symbol",
        "description": "One action-grammar symbol, at the time of the sample that completed it",
        "type": "object",
        "properties": {
            "timestamp": _TIME,
            "index": _INT,
            "symbol": _INT,
            "encoder": {"enum": ["FF", "AFF"]},
            "base": {"enum": [7, 19, 91]},
        },
        "required": ["timestamp", "index", "symbol", "encoder", "base"],
    },
    "pag.Annotation": {
        "title": "pag.Annotation",
        "description": "The rolling classifier's current behavior and outcome",
        "type": "object",
        "properties": {
            "timestamp": _TIME,
            "behavior": _STR,
            "behavior_scores": {"type": "object", "additionalProperties": _NUM},
            "outcome": _STR,
            "outcome_score": _NUM,
        },
        "required": ["timestamp", "behavior", "behavior_scores", "outcome", "outcome_score"],
    },
}


def topic(robot: str, stream: str) -> str:
    """MCAP topic of a robot's stream: ``/pag/<robot>/<stream>``."""
    return f"/pag/{robot}/{stream}"


def key(robot: str, stream: str) -> str:
    """Zenoh key expression of a robot's stream: ``pag/<robot>/<stream>``."""
    return f"pag/{robot}/{stream}"


def split_topic(name: str) -> tuple[str, str]:
    """``(robot, stream)`` from a topic or key such as ``/pag/r1/pose``; DecodeError otherwise."""
    parts = name.strip("/").split("/")
    if len(parts) != 3 or parts[0] != "pag" or not ROBOT_RE.match(parts[1]):
        raise DecodeError(f"{name!r} is not a pagstream stream name (pag/<robot>/<stream>)")
    return parts[1], parts[2]


def stamp(ns: int) -> dict[str, int]:
    """``{"sec", "nsec"}`` from integer nanoseconds (>= 0)."""
    ns = int(ns)
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def ns_from_stamp(d: Any) -> int:
    """Integer nanoseconds from a ``{"sec", "nsec"}`` mapping; DecodeError if malformed."""
    if not isinstance(d, dict):
        raise DecodeError("timestamp must be an object with sec and nsec")
    sec, nsec = d.get("sec"), d.get("nsec")
    if isinstance(sec, bool) or isinstance(nsec, bool) or not isinstance(sec, int) or not isinstance(nsec, int):
        raise DecodeError("timestamp.sec and timestamp.nsec must be integers")
    if sec < 0 or not 0 <= nsec < 1_000_000_000:
        raise DecodeError(f"timestamp out of range: sec={sec}, nsec={nsec}")
    return sec * 1_000_000_000 + nsec


def dumps(payload: dict[str, Any]) -> bytes:
    """Compact UTF-8 JSON bytes (NaN is not valid JSON and is refused)."""
    return json.dumps(payload, separators=(",", ":"), allow_nan=False).encode()


def loads(data: bytes | bytearray | memoryview | str) -> dict[str, Any]:
    """A JSON object from bytes; DecodeError for anything else.

    ``NaN``/``Infinity`` tokens (not JSON, but what some robot code writes) are accepted, so a
    non-finite coordinate reaches the encoder, which drops and counts it."""
    try:
        obj = orjson.loads(data)
    except orjson.JSONDecodeError:
        try:
            obj = json.loads(bytes(data) if not isinstance(data, str) else data)
        except (ValueError, UnicodeDecodeError) as err:
            raise DecodeError(f"not JSON: {err}") from err
    if type(obj) is not dict:
        raise DecodeError(f"expected a JSON object, got {type(obj).__name__}")
    return obj


def _num(d: Any, name: str) -> float:
    if not isinstance(d, dict):
        raise DecodeError(f"{name.rsplit('.', 1)[0]} must be an object")
    v = d.get(name.rsplit(".", 1)[-1])
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise DecodeError(f"{name} must be a number")
    return float(v)


_NUMBER = (float, int)


def _vec(d: Any, name: str, axes: str = "xyz") -> tuple[float, ...]:
    if type(d) is dict:
        vals = [d.get(a) for a in axes]
        if all(type(v) in _NUMBER for v in vals):  # the common case, without per-field calls
            return tuple(float(v) for v in vals)
    if not isinstance(d, dict):
        raise DecodeError(f"{name} must be an object")
    return tuple(_num(d, f"{name}.{a}") for a in axes)


# -- builders ---------------------------------------------------------------------------------
def pose_payload(t_ns: int, xyz, quat=(0.0, 0.0, 0.0, 1.0), frame_id: str = "world") -> dict[str, Any]:
    """``foxglove.PoseInFrame``: position in metres, orientation as a unit quaternion (x, y, z, w)."""
    x, y, z = (float(v) for v in xyz)
    qx, qy, qz, qw = (float(v) for v in quat)
    return {
        "timestamp": stamp(t_ns),
        "frame_id": frame_id,
        "pose": {"position": {"x": x, "y": y, "z": z}, "orientation": {"x": qx, "y": qy, "z": qz, "w": qw}},
    }


def pose_batch_payload(t_ns, xyz, quat=None, frame_id: str = "world") -> dict[str, Any]:
    """``pag.PoseBatch``: consecutive poses of one robot (times int ns (n,), positions m (n, 3),
    optional quaternions (n, 4)) in one message, for links where one message per pose costs too much."""
    out: dict[str, Any] = {
        "frame_id": frame_id,
        "timestamps": [stamp(t) for t in np.asarray(t_ns).tolist()],
        "positions": np.asarray(xyz, dtype=float).tolist(),
    }
    if quat is not None:
        out["orientations"] = np.asarray(quat, dtype=float).tolist()
    return out


def transition_payload(t_ns: int, behavior: str) -> dict[str, Any]:
    return {"timestamp": stamp(t_ns), "behavior": str(behavior)}


def wrench_payload(t_ns: int, force, torque) -> dict[str, Any]:
    """``pag.Wrench``: force in newtons, torque in newton metres."""
    fx, fy, fz = (float(v) for v in force)
    mx, my, mz = (float(v) for v in torque)
    return {"timestamp": stamp(t_ns), "force": {"x": fx, "y": fy, "z": fz}, "torque": {"x": mx, "y": my, "z": mz}}


def outcome_payload(t_ns: int, outcome: str, kind: str | None = None) -> dict[str, Any]:
    out: dict[str, Any] = {"timestamp": stamp(t_ns), "outcome": outcome}
    if kind:
        out["kind"] = kind
    return out


def symbol_payload(t_ns: int, index: int, symbol: int, encoder: str, base: int) -> dict[str, Any]:
    return {"timestamp": stamp(t_ns), "index": int(index), "symbol": int(symbol), "encoder": encoder, "base": int(base)}


def annotation_payload(
    t_ns: int, behavior: str, behavior_scores: dict[str, float], outcome: str, outcome_score: float
) -> dict[str, Any]:
    return {
        "timestamp": stamp(t_ns),
        "behavior": behavior,
        "behavior_scores": {k: float(v) for k, v in behavior_scores.items()},
        "outcome": outcome,
        "outcome_score": float(outcome_score),
    }


# -- parsers ----------------------------------------------------------------------------------
class Pose(NamedTuple):
    t_ns: int
    xyz: tuple[float, float, float]
    quat: tuple[float, float, float, float]
    frame_id: str


class PoseBatch(NamedTuple):
    """Consecutive poses: times (int ns, shape (n,)), positions (m, (n, 3)), quaternions ((n, 4))."""

    t_ns: np.ndarray
    xyz: np.ndarray
    quat: np.ndarray
    frame_id: str

    def poses(self) -> list[Pose]:
        """The batch as single poses."""
        return [
            Pose(int(t), tuple(p), tuple(q), self.frame_id)  # type: ignore[arg-type]
            for t, p, q in zip(self.t_ns.tolist(), self.xyz.tolist(), self.quat.tolist(), strict=True)
        ]


class Transition(NamedTuple):
    t_ns: int
    behavior: str


class Wrench(NamedTuple):
    t_ns: int
    force: tuple[float, float, float]
    torque: tuple[float, float, float]


class Outcome(NamedTuple):
    t_ns: int
    outcome: str
    kind: str | None


class Symbol(NamedTuple):
    t_ns: int
    index: int
    symbol: int
    encoder: str
    base: int


class Annotation(NamedTuple):
    t_ns: int
    behavior: str
    behavior_scores: dict[str, float]
    outcome: str
    outcome_score: float


def _obj(data: Any) -> dict[str, Any]:
    return data if isinstance(data, dict) else loads(data)


def log_payload(t_ns: int, message: str, level: str = "INFO", name: str = "pagstream") -> dict[str, Any]:
    """``foxglove.Log``, so Foxglove's log panel shows the grammar and the annotations."""
    return {
        "timestamp": stamp(t_ns),
        "level": LOG_LEVELS[level],
        "message": message,
        "name": name,
        "file": "",
        "line": 0,
    }


def parse_pose(data: Any) -> Pose:
    """A pose from a payload. Non-finite coordinates are kept (the encoder drops and counts them)."""
    d = _obj(data)
    try:  # the well-formed case in one pass; anything unusual takes the checks below
        ts, pose, frame = d["timestamp"], d["pose"], d.get("frame_id", "")
        sec, nsec = ts["sec"], ts["nsec"]
        p, q = pose["position"], pose["orientation"]
        x, y, z, qx, qy, qz, qw = p["x"], p["y"], p["z"], q["x"], q["y"], q["z"], q["w"]
        if (
            type(sec) is int
            and type(nsec) is int
            and sec >= 0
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
            return Pose(sec * 1_000_000_000 + nsec, (x, y, z), (qx, qy, qz, qw), frame)
    except (KeyError, TypeError):
        pass
    t = ns_from_stamp(d.get("timestamp"))
    pose = d.get("pose")
    if not isinstance(pose, dict):
        raise DecodeError("pose must be an object with position and orientation")
    xyz = _vec(pose.get("position"), "pose.position")
    ori = pose.get("orientation")
    quat = (0.0, 0.0, 0.0, 1.0) if ori is None else _vec(ori, "pose.orientation", "xyzw")
    frame = d.get("frame_id", "")
    if not isinstance(frame, str):
        raise DecodeError("frame_id must be a string")
    return Pose(t, xyz, quat, frame)  # type: ignore[arg-type]


def _rows(v: Any, width: int, name: str, n: int) -> np.ndarray:
    if not isinstance(v, list) or len(v) != n:
        raise DecodeError(f"{name} must be a list of {n} (one per timestamp)")
    try:
        a = np.array(v)
    except ValueError:
        a = None
    if a is None or a.shape != (n, width) or a.dtype.kind not in "if":
        raise DecodeError(f"{name} must hold lists of {width} numbers")
    return a.astype(np.float64, copy=False)


def parse_pose_batch(data: Any) -> PoseBatch:
    """A ``pag.PoseBatch``. Non-finite coordinates are kept (the encoder drops and counts them)."""
    d = _obj(data)
    stamps = d.get("timestamps")
    if not isinstance(stamps, list) or not 0 < len(stamps) <= MAX_BATCH:
        raise DecodeError(f"timestamps must be a list of 1 to {MAX_BATCH} {{sec, nsec}} objects")
    n = len(stamps)
    t = np.array([ns_from_stamp(s) for s in stamps], dtype=np.int64)
    xyz = _rows(d.get("positions"), 3, "positions", n)
    ori = d.get("orientations")
    quat = np.tile([0.0, 0.0, 0.0, 1.0], (n, 1)) if ori is None else _rows(ori, 4, "orientations", n)
    frame = d.get("frame_id", "")
    if not isinstance(frame, str):
        raise DecodeError("frame_id must be a string")
    return PoseBatch(t, xyz, quat, frame)


def parse_transition(data: Any) -> Transition:
    d = _obj(data)
    b = d.get("behavior")
    if not isinstance(b, str) or not b:
        raise DecodeError("behavior must be a non-empty string")
    return Transition(ns_from_stamp(d.get("timestamp")), b)


def parse_wrench(data: Any) -> Wrench:
    d = _obj(data)
    try:  # the well-formed case in one pass
        ts, f, m = d["timestamp"], d["force"], d["torque"]
        sec, nsec = ts["sec"], ts["nsec"]
        fx, fy, fz, mx, my, mz = f["x"], f["y"], f["z"], m["x"], m["y"], m["z"]
        if (
            type(sec) is int
            and type(nsec) is int
            and sec >= 0
            and 0 <= nsec < 1_000_000_000
            and type(fx) is float
            and type(fy) is float
            and type(fz) is float
            and type(mx) is float
            and type(my) is float
            and type(mz) is float
        ):
            return Wrench(sec * 1_000_000_000 + nsec, (fx, fy, fz), (mx, my, mz))
    except (KeyError, TypeError):
        pass
    return Wrench(ns_from_stamp(d.get("timestamp")), _vec(d.get("force"), "force"), _vec(d.get("torque"), "torque"))  # type: ignore[arg-type]


def parse_outcome(data: Any) -> Outcome:
    d = _obj(data)
    o = d.get("outcome")
    if o not in ("success", "failure"):
        raise DecodeError(f"outcome must be 'success' or 'failure', not {o!r}")
    kind = d.get("kind")
    if kind is not None and not isinstance(kind, str):
        raise DecodeError("kind must be a string")
    return Outcome(ns_from_stamp(d.get("timestamp")), o, kind)


def parse_symbol(data: Any) -> Symbol:
    d = _obj(data)
    vals = []
    for f in ("index", "symbol", "base"):
        v = d.get(f)
        if isinstance(v, bool) or not isinstance(v, int):
            raise DecodeError(f"{f} must be an integer")
        vals.append(v)
    enc = d.get("encoder")
    if enc not in ("FF", "AFF"):
        raise DecodeError(f"encoder must be 'FF' or 'AFF', not {enc!r}")
    return Symbol(ns_from_stamp(d.get("timestamp")), vals[0], vals[1], enc, vals[2])


def parse_annotation(data: Any) -> Annotation:
    d = _obj(data)
    scores = d.get("behavior_scores")
    if not isinstance(scores, dict) or not all(
        isinstance(v, (int, float)) and not isinstance(v, bool) for v in scores.values()
    ):
        raise DecodeError("behavior_scores must map names to numbers")
    os_ = d.get("outcome_score")
    if isinstance(os_, bool) or not isinstance(os_, (int, float)) or not math.isfinite(os_):
        raise DecodeError("outcome_score must be a finite number")
    b, o = d.get("behavior"), d.get("outcome")
    if not isinstance(b, str) or not isinstance(o, str):
        raise DecodeError("behavior and outcome must be strings")
    return Annotation(ns_from_stamp(d.get("timestamp")), b, {k: float(v) for k, v in scores.items()}, o, float(os_))


PARSERS = {
    "pose": parse_pose,
    "poses": parse_pose_batch,
    "transition": parse_transition,
    "wrench": parse_wrench,
    "outcome": parse_outcome,
    "grammar": parse_symbol,
    "annotation": parse_annotation,
}
