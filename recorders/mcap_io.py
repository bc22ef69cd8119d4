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

from mcap.exceptions import McapError
from mcap.reader import NonSeekingReader, make_reader
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType, Writer

from pagstream import records
from pagstream.errors import DecodeError, InputError
from pagstream.run import Run, run_records, runs_from_records

__all__ = [
    "schema_for",
    "schema_text",
    "McapRecordWriter",
    "McapMessage",
    "iter_messages",
    "read_metadata",
    "read_pagstream_runs",
    "write_run",
    "salvage_messages",
    "RUN_METADATA",
]

RUN_METADATA = "pag.run"
_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}


FOXGLOVE_SCHEMAS = Path(__file__).resolve().parent / "foxglove"


def schema_for(key: str) -> str:
    """Schema name of a pagstream key or topic (``pag/<robot>/<stream>``); other keys get ``pag.Raw``."""
    try:
        _, stream = records.split_topic(key)
    except DecodeError:
        return "pag.Raw"
    return records.schema_name(stream)


def schema_text(name: str) -> bytes:
    """The JSON Schema of a channel: Foxglove's published one for ``foxglove.*``, else pagstream's."""
    vendored = FOXGLOVE_SCHEMAS / f"{name}.json"
    if name.startswith("foxglove.") and vendored.exists():
        return vendored.read_bytes()
    schema = next((r.SCHEMA for r in records.RECORDS.values() if r.SCHEMA_NAME == name and r.SCHEMA), None)
    return json.dumps(schema or {"type": "object"}).encode()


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

    def write_record(self, robot: str, record: Any, log_time: int | None = None) -> None:
        """Write one record on ``/pag/<robot>/<stream>``; log time defaults to its time."""
        t = getattr(record, "t_ns", None) if log_time is None else log_time
        if not isinstance(t, int):
            t = int(record.t_ns[-1])  # a PoseBatch: its last pose
        self.write_raw(records.topic(robot, record.STREAM), record.SCHEMA_NAME, records.dumps(record.to_json()), t)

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


def write_run(run: Run, target: str | os.PathLike | IO[bytes], **writer_options: Any) -> dict[str, int]:
    """Write one run as an MCAP recording; returns the message count per topic."""
    with McapRecordWriter(target, **writer_options) as w:
        for t, _, record in run_records(run):
            w.write_record(run.robot, record, t)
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


def read_pagstream_runs(path: str | os.PathLike) -> list[Run]:
    """Every robot's run in a pagstream recording (one per robot with poses), in name order."""
    name = os.fspath(path)
    meta_by_robot: dict[str, dict[str, str]] = {}
    for mname, values in read_metadata(name):
        if mname == RUN_METADATA:
            meta_by_robot[values.get("robot", "")] = values
    counts: dict[str, int] = {}

    def parsed():
        for m in iter_messages(name):
            try:
                robot, stream = records.split_topic(m.topic)
            except DecodeError:
                continue
            if stream not in records.INPUT_STREAMS:
                continue
            counts[m.topic] = counts.get(m.topic, 0) + 1
            try:
                yield robot, records.parse(stream, m.data)
            except DecodeError as err:
                raise InputError(f"{name}: {m.topic} message {counts[m.topic]}: {err}") from None

    runs = runs_from_records(parsed(), meta_by_robot, Path(name).stem)
    if not runs:
        raise InputError(f"{name}: no /pag/<robot>/pose messages")
    return runs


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
