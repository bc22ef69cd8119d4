"""MCAP files of pagstream streams: JSON messages with JSON schemas, ZSTD-compressed chunks.

One topic per robot and stream (``/pag/<robot>/<stream>``), the design's schema names, and a
``pag.run`` metadata record (string values) describing the run.
"""

from __future__ import annotations

import json
import os
import struct
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import IO, Any, NamedTuple

import numpy as np
from mcap.exceptions import McapError
from mcap.reader import NonSeekingReader, make_reader
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType, Writer

from pagstream import messages as msg
from pagstream.errors import DecodeError, InputError
from pagstream.run import Run

__all__ = [
    "schema_for",
    "McapRecordWriter",
    "McapMessage",
    "iter_messages",
    "read_runs",
    "read_run",
    "write_run",
    "RUN_METADATA",
]

RUN_METADATA = "pag.run"
_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}


FOXGLOVE_SCHEMAS = Path(__file__).resolve().parent / "foxglove"


def schema_for(key: str) -> str:
    """Schema name of a pagstream key or topic (``pag/<robot>/<stream>``); other keys get ``pag.Raw``."""
    try:
        _, stream = msg.split_topic(key)
    except DecodeError:
        return "pag.Raw"
    return msg.STREAMS.get(stream, "pag.Raw")


def schema_text(name: str) -> bytes:
    """The JSON Schema of a channel: Foxglove's published one for ``foxglove.*``, else pagstream's."""
    vendored = FOXGLOVE_SCHEMAS / f"{name}.json"
    if name.startswith("foxglove.") and vendored.exists():
        return vendored.read_bytes()
    return json.dumps(msg.SCHEMAS.get(name, {"type": "object"})).encode()


class McapRecordWriter:
    """Writes pagstream messages to an MCAP file, registering schemas and channels on first use.

    Parameters
    ----------
    target : path or binary file
    chunk_size : int
        Bytes of messages per chunk before it is compressed and written.
    compression : {"zstd", "lz4", "none"}
    """

    def __init__(
        self, target: str | os.PathLike | IO[bytes], *, chunk_size: int = 256 * 1024, compression: str = "zstd"
    ):
        self._own = not hasattr(target, "write")
        self._f: IO[bytes] = open(target, "wb") if self._own else target  # type: ignore[arg-type]
        self.path = str(target) if self._own else getattr(target, "name", "<stream>")
        self._w = Writer(self._f, chunk_size=chunk_size, compression=_COMPRESSION[compression])
        self._w.start(profile="", library="pagstream")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._seq: dict[str, int] = {}
        self.counts: dict[str, int] = {}
        self._closed = False

    def _channel(self, topic: str, schema_name: str) -> int:
        ch = self._channels.get(topic)
        if ch is None:
            sid = self._schemas.get(schema_name)
            if sid is None:
                sid = self._w.register_schema(schema_name, SchemaEncoding.JSONSchema, schema_text(schema_name))
                self._schemas[schema_name] = sid
            ch = self._w.register_channel(topic, MessageEncoding.JSON, sid)
            self._channels[topic] = ch
            self._seq[topic] = 0
            self.counts[topic] = 0
        return ch

    def write_raw(
        self, topic: str, schema_name: str, data: bytes, log_time: int, publish_time: int | None = None
    ) -> None:
        """Write already-encoded JSON bytes on ``topic`` (ns times)."""
        ch = self._channel(topic, schema_name)
        seq = self._seq[topic]
        self._w.add_message(
            ch,
            log_time=int(log_time),
            publish_time=int(log_time if publish_time is None else publish_time),
            data=data,
            sequence=seq % (1 << 32),
        )
        self._seq[topic] = seq + 1
        self.counts[topic] += 1

    def write_key(self, key: str, data: bytes, log_time: int) -> None:
        """Write encoded bytes received on zenoh key ``key`` (topic ``/key``, its schema by name)."""
        self.write_raw("/" + key, schema_for(key), data, log_time)

    def write(self, robot: str, stream: str, payload: dict[str, Any], log_time: int | None = None) -> None:
        """Write one payload on ``/pag/<robot>/<stream>``; log time defaults to its timestamp."""
        t = msg.ns_from_stamp(payload["timestamp"]) if log_time is None else log_time
        topic = msg.topic(robot, stream)
        self.write_raw(topic, schema_for(topic), msg.dumps(payload), t)

    def add_metadata(self, name: str, values: dict[str, Any]) -> None:
        """A metadata record; values are converted to strings (MCAP requires it)."""
        self._w.add_metadata(name, {str(k): str(v) for k, v in values.items() if v is not None})

    def flush(self) -> None:
        """Close the open chunk and write it out: what is written survives a crash."""
        if not self._closed:
            self._w.flush()

    def close(self) -> None:
        """Write the summary and footer; the file is complete and seekable after this."""
        if self._closed:
            return
        self._closed = True
        self._w.finish()
        if self._own:
            self._f.close()
        else:
            self._f.flush()

    def __enter__(self) -> McapRecordWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def run_metadata(run: Run) -> dict[str, str]:
    """The ``pag.run`` record of a run."""
    meta = dict(run.metadata)
    meta.update(robot=run.robot, run=run.run_id, source=run.source)
    if run.outcome:
        meta["outcome"] = run.outcome
    if run.kind:
        meta["kind"] = run.kind
    return {k: str(v) for k, v in meta.items()}


def run_messages(run: Run) -> list[tuple[int, int, str, dict[str, Any]]]:
    """``(time ns, order, stream, payload)`` for every message of a run, sorted by time."""
    items: list[tuple[int, int, str, dict[str, Any]]] = []
    for t0, b in run.transitions:
        items.append((t0, 0, "transition", msg.transition_payload(t0, b)))
    for i in range(run.t.shape[0]):
        items.append((int(run.t[i]), 1, "pose", msg.pose_payload(run.t[i], run.xyz[i], run.quat[i], run.frame_id)))
    if run.wrench is not None and run.wrench_t is not None:
        for i in range(run.wrench_t.shape[0]):
            w = run.wrench[i]
            items.append((int(run.wrench_t[i]), 2, "wrench", msg.wrench_payload(run.wrench_t[i], w[:3], w[3:])))
    if run.outcome:
        end = int(run.t[-1]) if run.t.size else 0
        items.append((end, 3, "outcome", msg.outcome_payload(end, run.outcome, run.kind)))
    items.sort(key=lambda it: (it[0], it[1]))
    return items


def write_run(run: Run, target: str | os.PathLike | IO[bytes], **writer_options: Any) -> dict[str, int]:
    """Write one run as an MCAP recording; returns the message count per topic."""
    with McapRecordWriter(target, **writer_options) as w:
        for t, _, stream, payload in run_messages(run):
            w.write(run.robot, stream, payload, t)
        w.add_metadata(RUN_METADATA, run_metadata(run))
    return dict(w.counts)


class McapMessage(NamedTuple):
    topic: str
    schema: str
    log_time: int
    data: bytes


def iter_messages(path: str | os.PathLike, topics: Iterable[str] | None = None) -> Iterator[McapMessage]:
    """Messages of an MCAP file in log-time order; InputError naming the file if it is unreadable."""
    name = os.fspath(path)
    try:
        with open(name, "rb") as f:
            reader = make_reader(f)
            for schema, channel, m in reader.iter_messages(topics=list(topics) if topics is not None else None):
                yield McapMessage(channel.topic, schema.name if schema else "", m.log_time, bytes(m.data))
    except FileNotFoundError as err:
        raise InputError(f"{name}: no such file") from err
    except (McapError, struct.error, ValueError, UnicodeDecodeError) as err:
        raise InputError(f"{name}: not a readable MCAP file ({type(err).__name__}: {err})") from err


def read_metadata(path: str | os.PathLike) -> list[tuple[str, dict[str, str]]]:
    """All metadata records of a file as ``(name, values)``."""
    name = os.fspath(path)
    try:
        with open(name, "rb") as f:
            return [(m.name, dict(m.metadata)) for m in make_reader(f).iter_metadata()]
    except FileNotFoundError as err:
        raise InputError(f"{name}: no such file") from err
    except (McapError, struct.error, ValueError, UnicodeDecodeError) as err:
        raise InputError(f"{name}: not a readable MCAP file ({type(err).__name__}: {err})") from err


def read_runs(path: str | os.PathLike, ros=None) -> list[Run]:
    """Every robot's run in a recording (one per robot with a pose stream), in name order.

    A ROS 2 bag is read too (``ros``: a ``recorders.ros.RosOptions`` saying which topics to use)."""
    name = os.fspath(path)
    from .ros import is_ros_bag, ros_run

    if is_ros_bag(name):
        return [ros_run(name, ros)]
    meta_by_robot: dict[str, dict[str, str]] = {}
    for mname, values in read_metadata(name):
        if mname == RUN_METADATA:
            meta_by_robot[values.get("robot", "")] = values
    poses: dict[str, list[msg.Pose]] = {}
    trans: dict[str, list[tuple[int, str]]] = {}
    wrench: dict[str, list[msg.Wrench]] = {}
    outcome: dict[str, msg.Outcome] = {}
    counts: dict[str, int] = {}
    for m in iter_messages(name):
        try:
            robot, stream = msg.split_topic(m.topic)
        except DecodeError:
            continue
        if stream not in msg.INPUT_STREAMS:
            continue
        counts[m.topic] = counts.get(m.topic, 0) + 1
        try:
            if stream == "pose":
                poses.setdefault(robot, []).append(msg.parse_pose(m.data))
            elif stream == "poses":
                poses.setdefault(robot, []).extend(msg.parse_pose_batch(m.data).poses())
            elif stream == "transition":
                tr = msg.parse_transition(m.data)
                trans.setdefault(robot, []).append((tr.t_ns, tr.behavior))
            elif stream == "wrench":
                wrench.setdefault(robot, []).append(msg.parse_wrench(m.data))
            else:
                outcome[robot] = msg.parse_outcome(m.data)
        except DecodeError as err:
            raise InputError(f"{name}: {m.topic} message {counts[m.topic]}: {err}") from err
    if not poses:
        raise InputError(f"{name}: no /pag/<robot>/pose messages")
    runs = []
    for robot in sorted(poses):
        ps = poses[robot]
        meta = meta_by_robot.get(robot) or (meta_by_robot.get("") if len(poses) == 1 else None) or {}
        ws = wrench.get(robot)
        oc = outcome.get(robot)
        runs.append(
            Run(
                robot=robot,
                run_id=meta.get("run", f"{Path(name).stem}:{robot}"),
                t=np.array([p.t_ns for p in ps], dtype=np.int64),
                xyz=np.array([p.xyz for p in ps], dtype=float),
                quat=np.array([p.quat for p in ps], dtype=float),
                frame_id=ps[0].frame_id,
                transitions=trans.get(robot, []),
                wrench_t=None if not ws else np.array([w.t_ns for w in ws], dtype=np.int64),
                wrench=None if not ws else np.array([w.force + w.torque for w in ws], dtype=float),
                outcome=oc.outcome if oc else meta.get("outcome") or None,
                kind=(oc.kind if oc and oc.kind else meta.get("kind")) or None,
                source=meta.get("source", ""),
                metadata=meta,
            )
        )
    return runs


def read_run(path: str | os.PathLike, ros=None) -> Run:
    """The single run of a one-robot recording."""
    runs = read_runs(path, ros)
    if len(runs) != 1:
        raise InputError(
            f"{os.fspath(path)}: holds {len(runs)} robots ({', '.join(r.robot for r in runs)}); expected one"
        )
    return runs[0]


def salvage_messages(path: str | os.PathLike) -> tuple[list[tuple[Any, Any, Any]], str | None]:
    """Every message of a possibly truncated file, in file order, and the error that stopped reading."""
    out = []
    with open(path, "rb") as f:
        try:
            for rec in NonSeekingReader(f).iter_messages(log_time_order=False):
                out.append(rec)
        except (McapError, struct.error, EOFError) as err:
            return out, f"{type(err).__name__}: {err}"
    return out, None
