"""MCAP files of pagstream streams: JSON messages with JSON schemas, ZSTD-compressed chunks.

One topic per robot and stream (``/pag/<robot>/<stream>``), the design's schema names, and a
``pag.run`` metadata record (string values) describing the run.
"""

from __future__ import annotations

import contextlib
import heapq
import io
import json
import os
import struct
import zlib
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import IO, Any, NamedTuple

import lz4.frame
import zstandard
from mcap.data_stream import ReadDataStream, RecordBuilder
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.reader import FOOTER_SIZE, McapReader
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    McapRecord,
    Message,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
)
from mcap.stream_reader import MAGIC_SIZE as _MAGIC_SIZE
from mcap.summary import Summary
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import MCAP0_MAGIC, CompressionType, Writer

from pagstream import records
from pagstream.errors import DecodeError, InputError, OutputError
from pagstream.run import Run, run_records, runs_from_records

from .outputs import check_not_special, output_error, partial_name, why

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
    "SafeMcapReader",
    "salvage_messages",
    "Salvage",
    "MAX_CHUNK_UNCOMPRESSED",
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


class _RecordFile:
    """The file under a ``McapRecordWriter`` that opened it: every write goes straight to the OS, and
    ``commit()`` marks the end of complete records. A write that fails cuts the file back to the last
    mark, so the file always ends on a record boundary (``pagstream recover`` reads every chunk in it)."""

    def __init__(self, path: str | os.PathLike):
        self._f = open(path, "wb", buffering=0)  # noqa: SIM115 (closed by close())
        self._pos = self.committed = 0

    def write(self, data: bytes) -> int:
        view = memoryview(data)
        try:
            while view:
                view = view[self._f.write(view) :]
        except OSError:
            self.cut()
            raise
        self._pos += len(data)
        return len(data)

    def tell(self) -> int:
        return self._pos

    def flush(self) -> None:
        pass

    def commit(self) -> None:
        self.committed = self._pos

    def cut(self) -> None:
        """Drop what was written after the last commit (a record cut short by a failed write)."""
        with contextlib.suppress(OSError):
            self._f.truncate(self.committed)
            self._f.seek(self.committed)
            self._pos = self.committed

    def close(self) -> None:
        self._f.close()


_MESSAGE_OVERHEAD = 31  # bytes of a Message record besides its data (opcode, length, ids, times)


class McapRecordWriter:
    """Writes pagstream messages to an MCAP file, registering schemas and channels on first use.

    Parameters
    ----------
    target : path or binary file
    chunk_size : int
        Bytes of messages per chunk before it is compressed and written.
    compression : {"zstd", "lz4", "none"}
    replace : bool
        Write a hidden file beside ``target`` and put it in place of ``target`` only when it is
        complete (``close``); on an error it is removed and ``target`` is left as it was. For outputs
        that can be made again (imports, copies); a recording of a live stream writes in place.

    Writing to a path, an OS error (a full disk, a read-only file system ...) is an ``OutputError``
    naming the file and saying how much it holds: the file is cut back to its last complete chunk
    and finished without a summary when the disk takes the few bytes that needs, so it stays
    readable (and ``pagstream recover`` can always rebuild it).
    """

    def __init__(
        self,
        target: str | os.PathLike | IO[bytes],
        *,
        chunk_size: int = 256 * 1024,
        compression: str = "zstd",
        replace: bool = False,
        profile: str = "",
    ):
        self._own = not hasattr(target, "write")
        self.path = os.fspath(target) if self._own else getattr(target, "name", "<stream>")
        if self._own:
            check_not_special(self.path)
        self._replace = replace and self._own
        self._file = self.path if not self._replace else os.fspath(partial_name(self.path))
        self._chunk_size = chunk_size
        self._pending = self._pending_bytes = 0  # messages (and their bytes) in the open chunk
        self.committed = 0  # messages in complete chunks on disk
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._seq: dict[str, int] = {}
        self.counts: dict[str, int] = {}
        self._closed = False
        try:
            if self._own:
                Path(self._file).parent.mkdir(parents=True, exist_ok=True)
            self._f: Any = _RecordFile(self._file) if self._own else target
            # chunks are closed here (write_raw), not by the library, so that each one is committed
            self._w = Writer(self._f, chunk_size=2**62, compression=_COMPRESSION[compression])
            self._w.start(profile=profile, library="pagstream")
        except OSError as err:
            self._closed = True
            if self._own and hasattr(self, "_f"):  # not even a header: nothing worth keeping
                with contextlib.suppress(OSError):
                    self._f.close()
                    os.unlink(self._file)
            raise output_error(self.path, err) from None
        self._commit()

    def _commit(self) -> None:
        if self._own:
            self._f.commit()
        self.committed += self._pending
        self._pending = self._pending_bytes = 0

    def _failed(self, err: OSError) -> OutputError:
        """Stop writing after ``err``: the file ends at its last complete chunk; finish it if possible."""
        self._closed = True
        if not self._own:
            return output_error(self.path, err)
        what = f"cannot write: {why(err)}"
        if self._replace:
            with contextlib.suppress(OSError):
                self._f.close()
                os.unlink(self._file)
            kept = "the file already there is kept" if os.path.exists(self.path) else "nothing written"
            return OutputError(f"{self.path}: {what}; {kept}")
        self._f.cut()
        try:  # a data section end and a footer without summary: 50 bytes, and readers take the file as it is
            b = RecordBuilder()
            DataEnd(data_section_crc=0).write(b)
            Footer(summary_start=0, summary_offset_start=0, summary_crc=0).write(b)
            self._f.write(b.end() + MCAP0_MAGIC)
            self._f.commit()
            kept = "finished without its summary index"
        except OSError:
            kept = f"not finished: `pagstream recover {self.path} -o FIXED.mcap` reads it"
        with contextlib.suppress(OSError):
            self._f.close()
        return OutputError(
            f"{self.path}: {what}; stopped writing: the file keeps the {self.committed} messages of its "
            f"complete chunks ({self._pending} later ones lost), {kept}"
        )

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
        if self._closed:
            raise OutputError(f"{self.path}: already closed")
        log_time = int(log_time)
        publish_time = log_time if publish_time is None else int(publish_time)
        if not (0 <= log_time < 2**64 and 0 <= publish_time < 2**64):
            raise InputError(f"{topic}: time {min(log_time, publish_time)} ns is outside MCAP's 0..2^64-1 ns")
        ch = self._channel(topic, schema_name)
        seq = self._seq[topic]
        self._w.add_message(
            ch,
            log_time=log_time,
            publish_time=publish_time,
            data=data,
            sequence=seq % (1 << 32),
        )
        self._seq[topic] = seq + 1
        self.counts[topic] += 1
        self._pending += 1
        self._pending_bytes += len(data) + _MESSAGE_OVERHEAD
        if self._pending_bytes > self._chunk_size:
            self.flush()

    def write_cdr(
        self, topic: str, msgtype: str, msgdef: str, data: bytes, log_time: int, publish_time: int, metadata: dict
    ) -> None:
        """Write a CDR message of ROS 2 type ``msgtype`` (schema ``ros2msg`` ``msgdef``, registered with
        the channel and its ``metadata`` on first use), as a ROS 2 MCAP bag holds it."""
        if topic not in self._channels:
            sid = self._schemas.get(msgtype)
            if sid is None:
                sid = self._schemas[msgtype] = self._w.register_schema(msgtype, "ros2msg", msgdef.encode())
            self._channels[topic] = self._w.register_channel(topic, "cdr", sid, metadata)
            self._seq[topic] = 0
            self.counts[topic] = 0
        self.write_raw(topic, msgtype, data, log_time, publish_time)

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
        if self._closed:
            raise OutputError(f"{self.path}: already closed")
        try:
            self._w.add_metadata(name, {str(k): str(v) for k, v in values.items() if v is not None})
        except OSError as err:
            raise self._failed(err) from None
        if self._own:
            self._f.commit()  # a complete record; the open chunk's messages are not in the file yet

    def flush(self) -> None:
        """Close the open chunk and write it out: what is written survives a crash."""
        if self._closed:
            return
        try:
            self._w.flush()
        except OSError as err:
            raise self._failed(err) from None
        self._commit()

    def close(self) -> None:
        """Write the summary and footer; the file is complete and seekable after this (and, with
        ``replace``, in place of the target)."""
        if self._closed:
            return
        self.flush()  # the last chunk is kept even if the summary does not fit
        try:
            self._w.finish()
        except OSError as err:
            raise self._failed(err) from None
        self._closed = True
        self._commit()
        if self._own:
            try:
                self._f.close()
                if self._replace:
                    os.replace(self._file, self.path)
            except OSError as err:
                with contextlib.suppress(OSError):
                    os.unlink(self._file)
                raise output_error(self.path, err) from None
        else:
            self._f.flush()

    def abort(self) -> None:
        """Stop without finishing: with ``replace`` the hidden file is removed and the target kept;
        otherwise the file is finished as ``close`` does (a recording keeps what it has)."""
        if self._closed:
            return
        if not self._replace:
            self.close()
            return
        self._closed = True
        with contextlib.suppress(OSError):
            self._f.close()
            os.unlink(self._file)

    def __enter__(self) -> McapRecordWriter:
        return self

    def __exit__(self, exc_type, *exc: object) -> None:
        if exc_type is not None and self._replace:
            self.abort()
        else:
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


# ---------------------------------------------------------------------------------------------
# Reading MCAP files that may be damaged or hostile.
#
# The mcap library decompresses a chunk in ``mcap.stream_reader.get_chunk_data_stream`` (called by
# ``breakup_chunk`` from SeekingReader.iter_messages and from StreamReader.records, which also serves
# NonSeekingReader, SeekingReader.get_summary and the no-summary fallbacks): zstd through
# ``zstandard.decompress`` (which allocates the frame's own content size, whatever the chunk
# declares) and lz4 through ``lz4.frame.decompress`` (no limit at all). So every pagstream reader
# goes through ``SafeMcapReader`` below instead: a subclass of the library's ``McapReader`` (so
# ``iter_decoded_messages`` works unchanged) that walks the records itself, parses them with the
# library's record classes, checks a chunk's declared size before touching its data, and
# decompresses with the output bounded by that declared size.

MAX_CHUNK_UNCOMPRESSED = 64 * 2**20
"""Largest uncompressed size (bytes) a chunk may declare; a larger one is refused before it is
decompressed. Our writer closes chunks at 256 KiB (``write_run``) to 4 MiB (``record``,
``analyze --record``); rosbag2 and the mcap library default to about 1 MiB. 64 MiB is 16x our
largest chunk and leaves room for big single messages (images), while a 16 KB file can no longer
declare 512 MB of zeros."""
MAX_UNCOMPRESSED_FLOOR = 256 * 2**20
MAX_UNCOMPRESSED_RATIO = 100
"""The chunks read from one file may declare at most ``MAX_UNCOMPRESSED_FLOOR`` +
``MAX_UNCOMPRESSED_RATIO`` x the file size in total. Our recordings hold ~4x their file size, ZSTD
JSON ~10x; zeros compress ~30,000x, so a small file of many chunks just under the per-chunk cap is
refused too, instead of keeping a command busy for minutes."""
MAX_RECORD = MAX_CHUNK_UNCOMPRESSED + 2**20
"""Largest record read into memory (a chunk's compressed data, a message or summary record); bigger
attachments and unknown records are stepped over without being read."""

_MAGIC = b"\x89MCAP0\r\n"
_FRAME = struct.Struct("<BQ")  # opcode, record length
_CHUNK_HEAD = struct.Struct("<QQQII")  # start, end, uncompressed size, uncompressed crc, compression length
_MESSAGE_HEAD = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time
_PARSERS = {
    Opcode.HEADER: Header.read,
    Opcode.FOOTER: Footer.read,
    Opcode.SCHEMA: Schema.read,
    Opcode.CHANNEL: Channel.read,
    Opcode.ATTACHMENT: Attachment.read,
    Opcode.METADATA: Metadata.read,
    Opcode.CHUNK_INDEX: ChunkIndex.read,
    Opcode.ATTACHMENT_INDEX: AttachmentIndex.read,
    Opcode.METADATA_INDEX: MetadataIndex.read,
    Opcode.STATISTICS: Statistics.read,
}
_SUMMARY_RECORDS = {
    Opcode.SCHEMA,
    Opcode.CHANNEL,
    Opcode.CHUNK_INDEX,
    Opcode.ATTACHMENT_INDEX,
    Opcode.METADATA_INDEX,
    Opcode.STATISTICS,
}


class McapLimitError(McapError):
    """A chunk declares more uncompressed data than pagstream reads (``MAX_CHUNK_UNCOMPRESSED``, or the
    file's total budget): refused before decompressing. The message is complete but for the file name."""


class DamagedChunk(McapError):
    """One chunk cannot be decompressed or parsed, or its CRC does not match; the others may be fine."""


class McapFileError(McapError):
    """The file's structure is unusable (no magic, no footer, a record running past the end ...)."""


def _mib(n: int) -> str:
    return f"{n / 2**20:.1f}".removesuffix(".0")


def _chunk_limit_message(pos: int, size: int) -> str:
    declared = _mib(size) + " MiB"
    if declared == _mib(MAX_CHUNK_UNCOMPRESSED) + " MiB":  # just above: rounding would hide it
        declared = f"{size} bytes"
    return f"chunk at byte {pos} declares {declared} uncompressed, above the {_mib(MAX_CHUNK_UNCOMPRESSED)} MiB limit"


class _ChunkHead(NamedTuple):
    pos: int  # byte offset of the chunk record (its opcode)
    message_start_time: int
    uncompressed_size: int
    uncompressed_crc: int
    compression: str
    data_offset: int
    data_length: int


def _parse_message(body: bytes, where: str) -> Message:
    if len(body) < _MESSAGE_HEAD.size:
        raise McapFileError(f"{where}: message record of {len(body)} bytes, shorter than its header")
    channel_id, sequence, log_time, publish_time = _MESSAGE_HEAD.unpack_from(body)
    return Message(
        channel_id=channel_id, sequence=sequence, log_time=log_time, publish_time=publish_time, data=body[22:]
    )


def _parse_record(opcode: int, body: bytes, where: str) -> McapRecord:
    """One record (not a chunk) from its body, with the library's parsers."""
    if opcode == Opcode.MESSAGE:
        return _parse_message(body, where)
    try:
        return _PARSERS[opcode](ReadDataStream(io.BytesIO(body)))
    except (McapError, struct.error, ValueError) as err:  # ValueError covers UnicodeDecodeError
        raise McapFileError(f"{where}: unreadable {Opcode(opcode).name} record ({type(err).__name__}: {err})") from err


def _unzstd(data: bytes, limit: int) -> bytes:
    """At most ``limit + 1`` bytes of a zstd stream (so an over-long output is seen, never produced)."""
    parts, total = [], 0
    with zstandard.ZstdDecompressor().stream_reader(data, read_across_frames=True) as r:
        while total <= limit:
            block = r.read(min(limit + 1 - total, 1 << 20))
            if not block:
                break
            parts.append(block)
            total += len(block)
    return b"".join(parts)


def _unlz4(data: bytes, limit: int) -> bytes:
    """At most ``limit + 1`` bytes of one or more lz4 frames."""
    parts, total = [], 0
    rest = data
    while rest and total <= limit:  # each frame consumes input, so this ends
        d = lz4.frame.LZ4FrameDecompressor()
        parts.append(d.decompress(rest, max_length=limit + 1 - total))
        total += len(parts[-1])
        if not d.eof:
            if total <= limit:
                raise DamagedChunk("lz4 data is cut off")
            break
        rest = d.unused_data
    return b"".join(parts)


class SafeMcapReader(McapReader):
    """A seeking MCAP reader for files that may be damaged or hostile.

    Same interface as the library's readers (``iter_messages``, ``iter_decoded_messages``,
    ``get_summary``, ``iter_metadata``, ``iter_attachments``), but: a chunk declaring more than
    ``MAX_CHUNK_UNCOMPRESSED`` bytes (in its record or its chunk index), or more than the file's budget
    in total, raises ``McapLimitError`` before anything is decompressed; decompression never produces
    more than the declared size; CRCs are checked when nonzero (``DamagedChunk``); no record is read
    into memory past ``MAX_RECORD`` or past the end of the file; every loop advances through the file.
    Errors are ``McapError`` subclasses without the file name (callers add it).
    """

    def __init__(self, stream: IO[bytes], decoder_factories: Iterable[Any] = ()):
        super().__init__(decoder_factories=decoder_factories)
        self._f = stream
        self.size = stream.seek(0, io.SEEK_END)
        stream.seek(0)
        if self.size < len(_MAGIC) or stream.read(len(_MAGIC)) != _MAGIC:
            raise McapFileError("no MCAP magic at the start")
        self._summary: Summary | None | bool = False  # False: not read yet
        self.budget = MAX_UNCOMPRESSED_FLOOR + MAX_UNCOMPRESSED_RATIO * self.size
        self.declared = 0  # uncompressed bytes of the chunks decompressed so far

    # -- framing ------------------------------------------------------------------------------
    def frame(self, pos: int, end: int | None = None) -> tuple[int, int]:
        """``(opcode, length)`` of the record at ``pos``; McapFileError if it does not fit before ``end``."""
        end = self.size if end is None else end
        if end - pos < _FRAME.size:
            raise McapFileError(f"record at byte {pos} is cut off (the file ends at byte {self.size})")
        self._f.seek(pos)
        opcode, length = _FRAME.unpack(self._f.read(_FRAME.size))
        if length > end - pos - _FRAME.size:
            raise McapFileError(
                f"record at byte {pos} (opcode {opcode:#04x}) claims {length} bytes, past the end of the "
                f"{'file' if end == self.size else 'section'} at byte {end}"
            )
        return opcode, length

    def frames(self, start: int, end: int) -> Iterator[tuple[int, int, int]]:
        """``(pos, opcode, length)`` of the records from ``start`` to a footer or ``end``."""
        pos = start
        while pos < end:
            opcode, length = self.frame(pos, end)
            yield pos, opcode, length
            if opcode == Opcode.FOOTER:
                return
            pos += _FRAME.size + length  # at least 9 bytes further

    def record(self, pos: int, opcode: int, length: int) -> McapRecord:
        """The (non-chunk) record at ``pos``."""
        if length > MAX_RECORD:
            raise McapFileError(f"record at byte {pos} is {_mib(length)} MiB, above the {_mib(MAX_RECORD)} MiB limit")
        self._f.seek(pos + _FRAME.size)
        return _parse_record(opcode, self._f.read(length), f"byte {pos}")

    def record_at(self, pos: int, opcode: int) -> McapRecord:
        """The record an index points at, which must have ``opcode``."""
        if not _MAGIC_SIZE <= pos < self.size:
            raise McapFileError(f"an index points at byte {pos}, outside the file")
        found, length = self.frame(pos)
        if found != opcode:
            raise McapFileError(f"an index points at byte {pos}, which holds no {Opcode(opcode).name} record")
        return self.record(pos, opcode, length)

    # -- chunks -------------------------------------------------------------------------------
    def chunk_head(self, pos: int, length: int) -> _ChunkHead:
        """The header of the chunk at ``pos`` (its data is not read); McapLimitError if it declares too much."""
        if length < _CHUNK_HEAD.size + 8:
            raise DamagedChunk(f"chunk at byte {pos}: record of {length} bytes is too short")
        self._f.seek(pos + _FRAME.size)
        start, _, usize, crc, clen = _CHUNK_HEAD.unpack(self._f.read(_CHUNK_HEAD.size))
        if usize > MAX_CHUNK_UNCOMPRESSED:
            raise McapLimitError(_chunk_limit_message(pos, usize))
        if clen > 32 or _CHUNK_HEAD.size + clen + 8 > length:
            raise DamagedChunk(f"chunk at byte {pos}: bad compression field ({clen} bytes)")
        try:
            compression = self._f.read(clen).decode("ascii")
        except UnicodeDecodeError as err:
            raise DamagedChunk(f"chunk at byte {pos}: bad compression name") from err
        (dlen,) = struct.unpack("<Q", self._f.read(8))
        data_offset = pos + _FRAME.size + _CHUNK_HEAD.size + clen + 8
        if dlen > pos + _FRAME.size + length - data_offset:
            raise DamagedChunk(f"chunk at byte {pos}: its data ({dlen} bytes) runs past the record")
        return _ChunkHead(pos, start, usize, crc, compression, data_offset, dlen)

    def chunk_records(self, head: _ChunkHead) -> list[McapRecord]:
        """The schema, channel and message records of a chunk (decompressed within its declared size)."""
        pos, usize = head.pos, head.uncompressed_size
        if self.declared + usize > self.budget:
            raise McapLimitError(
                f"chunk at byte {pos} would bring the data decompressed from this {_mib(self.size)} MiB file to "
                f"{_mib(self.declared + usize)} MiB, above the limit of {_mib(MAX_UNCOMPRESSED_FLOOR)} MiB + "
                f"{MAX_UNCOMPRESSED_RATIO}x the file size"
            )
        if head.data_length > MAX_RECORD:
            raise DamagedChunk(f"chunk at byte {pos}: {_mib(head.data_length)} MiB of compressed data")
        self.declared += usize
        self._f.seek(head.data_offset)
        data = self._f.read(head.data_length)
        try:
            if head.compression == "":
                out = data
            elif head.compression == "zstd":
                out = _unzstd(data, usize)
            elif head.compression == "lz4":
                out = _unlz4(data, usize)
            else:
                raise DamagedChunk(f"chunk at byte {pos}: unknown compression {head.compression!r}")
        except (zstandard.ZstdError, RuntimeError, ValueError) as err:  # lz4 raises RuntimeError
            raise DamagedChunk(f"chunk at byte {pos}: {head.compression} data is damaged ({err})") from err
        if len(out) != usize:
            more = "more than" if len(out) > usize else "not"
            raise DamagedChunk(f"chunk at byte {pos}: decompresses to {more} the {usize} bytes it declares")
        if head.uncompressed_crc and zlib.crc32(out) != head.uncompressed_crc:
            raise DamagedChunk(f"chunk at byte {pos}: CRC mismatch (the data is damaged)")
        records: list[McapRecord] = []
        i, n = 0, len(out)
        try:
            while i < n:  # every record is at least 9 bytes
                if n - i < _FRAME.size:
                    raise McapFileError("the last record is cut off")
                opcode, length = _FRAME.unpack_from(out, i)
                i += _FRAME.size
                if length > n - i:
                    raise McapFileError(f"a record of {length} bytes runs past the chunk")
                if opcode in (Opcode.MESSAGE, Opcode.SCHEMA, Opcode.CHANNEL):
                    records.append(_parse_record(opcode, out[i : i + length], f"offset {i - 9}"))
                elif opcode == 0:
                    raise McapFileError("invalid opcode 0")
                i += length  # other opcodes: records this reader does not know; skipped
        except McapFileError as err:
            raise DamagedChunk(f"chunk at byte {pos}: {err}") from err
        return records

    def check_chunk_indexes(self, indexes: Iterable[ChunkIndex]) -> None:
        """McapLimitError before any decompression if the indexed chunks declare too much."""
        total = 0
        for ci in indexes:
            if ci.uncompressed_size > MAX_CHUNK_UNCOMPRESSED:
                raise McapLimitError(_chunk_limit_message(ci.chunk_start_offset, ci.uncompressed_size))
            total += ci.uncompressed_size
        if total > self.budget:
            raise McapLimitError(
                f"its chunks declare {_mib(total)} MiB uncompressed in a {_mib(self.size)} MiB file, above the "
                f"limit of {_mib(MAX_UNCOMPRESSED_FLOOR)} MiB + {MAX_UNCOMPRESSED_RATIO}x the file size"
            )

    # -- McapReader ---------------------------------------------------------------------------
    def get_header(self) -> Header:
        opcode, length = self.frame(_MAGIC_SIZE)
        if opcode != Opcode.HEADER:
            raise McapFileError("no header record after the magic")
        return self.record(_MAGIC_SIZE, opcode, length)  # type: ignore[return-value]

    def footer(self) -> tuple[int, Footer]:
        """``(byte offset, record)`` of the footer; McapFileError if the file does not end with one."""
        pos = self.size - _MAGIC_SIZE - FOOTER_SIZE
        if pos < _MAGIC_SIZE:
            raise McapFileError(f"no footer: the file is only {self.size} bytes (truncated, or not an MCAP file)")
        self._f.seek(pos)
        tail = self._f.read(FOOTER_SIZE + _MAGIC_SIZE)
        opcode, length = _FRAME.unpack_from(tail)
        if opcode != Opcode.FOOTER or length != FOOTER_SIZE - _FRAME.size or tail[-_MAGIC_SIZE:] != _MAGIC:
            raise McapFileError(
                "no footer at the end: the file is truncated or was not finished (pagstream recover salvages it)"
            )
        return pos, _parse_record(opcode, tail[_FRAME.size : FOOTER_SIZE], "footer")  # type: ignore[return-value]

    def get_summary(self) -> Summary | None:
        if self._summary is not False:
            return self._summary  # type: ignore[return-value]
        footer_pos, footer = self.footer()
        summary = None
        if footer.summary_start:
            if not _MAGIC_SIZE <= footer.summary_start <= footer_pos:
                raise McapFileError(f"the footer puts the summary at byte {footer.summary_start}, outside the file")
            summary = Summary()
            for pos, opcode, length in self.frames(footer.summary_start, footer_pos):
                if opcode not in _SUMMARY_RECORDS:
                    continue  # chunks are never decompressed here
                rec = self.record(pos, opcode, length)
                if isinstance(rec, Schema):
                    summary.schemas[rec.id] = rec
                elif isinstance(rec, Channel):
                    summary.channels[rec.id] = rec
                elif isinstance(rec, ChunkIndex):
                    summary.chunk_indexes.append(rec)
                elif isinstance(rec, AttachmentIndex):
                    summary.attachment_indexes.append(rec)
                elif isinstance(rec, MetadataIndex):
                    summary.metadata_indexes.append(rec)
                elif isinstance(rec, Statistics):
                    summary.statistics = rec
        self._summary = summary
        return summary

    def _data_records(self, wanted: set[int]) -> Iterator[tuple[int, McapRecord]]:
        """Records of the data section in file order (chunks expanded when MESSAGE is wanted)."""
        end = self.footer()[0]
        for pos, opcode, length in self.frames(_MAGIC_SIZE, end):
            if opcode == Opcode.DATA_END:
                return
            if opcode == Opcode.CHUNK and Opcode.MESSAGE in wanted:
                for rec in self.chunk_records(self.chunk_head(pos, length)):
                    yield pos, rec
            elif opcode in wanted or opcode in (Opcode.SCHEMA, Opcode.CHANNEL) and Opcode.MESSAGE in wanted:
                yield pos, self.record(pos, opcode, length)

    def _indexed(self, indexes: list, opcode: int) -> Iterator[Any]:
        for ix in indexes:
            yield self.record_at(ix.offset, opcode)

    def iter_metadata(self) -> Iterator[Metadata]:
        summary = self.get_summary()
        if summary is not None and summary.metadata_indexes:
            yield from self._indexed(summary.metadata_indexes, Opcode.METADATA)
            return
        # no index: scan the data section (chunks are stepped over, never decompressed)
        for _, rec in self._data_records({Opcode.METADATA}):
            yield rec  # type: ignore[misc]

    def iter_attachments(self) -> Iterator[Attachment]:
        summary = self.get_summary()
        if summary is not None and summary.attachment_indexes:
            yield from self._indexed(summary.attachment_indexes, Opcode.ATTACHMENT)
            return
        # no index: scan the data section (chunks are stepped over, never decompressed)
        for _, rec in self._data_records({Opcode.ATTACHMENT}):
            yield rec  # type: ignore[misc]

    def iter_messages(  # type: ignore[override]
        self,
        topics: Iterable[str] | str | None = None,
        start_time: int | None = None,
        end_time: int | None = None,
        log_time_order: bool = True,
        reverse: bool = False,
        *,
        starting_at: int | None = None,
        starting_after: int | None = None,
        ending_at: int | None = None,
        ending_before: int | None = None,
    ) -> Iterator[tuple[Schema | None, Channel, Message]]:
        """Messages in log-time order (ties in file order), or in file order; same bounds as the library's."""
        wanted = {topics} if isinstance(topics, str) else None if topics is None else set(topics)
        lo = starting_at if starting_at is not None else start_time
        lo = starting_after + 1 if starting_after is not None else lo
        hi = ending_before if ending_before is not None else end_time
        hi = ending_at + 1 if ending_at is not None else hi
        items = self._messages(wanted, lo, hi, log_time_order and not reverse)
        if reverse and log_time_order:
            items = iter(sorted(items, key=lambda it: it[2].log_time, reverse=True))
        yield from items

    def _messages(self, topics: set[str] | None, lo: int | None, hi: int | None, ordered: bool):
        summary = self.get_summary()
        schemas = dict(summary.schemas) if summary else {}
        channels = dict(summary.channels) if summary else {}

        def keep(rec: McapRecord) -> tuple[Schema | None, Channel, Message] | None:
            if isinstance(rec, Schema):
                schemas.setdefault(rec.id, rec)
            elif isinstance(rec, Channel):
                channels.setdefault(rec.id, rec)
            elif isinstance(rec, Message):
                ch = channels.get(rec.channel_id)
                if ch is None:
                    raise McapFileError(f"a message on channel {rec.channel_id}, which is never defined")
                if (topics is None or ch.topic in topics) and (lo is None or rec.log_time >= lo):
                    if hi is None or rec.log_time < hi:
                        return schemas.get(ch.schema_id) if ch.schema_id else None, ch, rec
            return None

        if summary is None or not summary.chunk_indexes:
            found = (t for _, rec in self._data_records({Opcode.MESSAGE}) if (t := keep(rec)) is not None)
            # no index to merge with: sort in memory, as the library does
            yield from sorted(found, key=lambda t: t[2].log_time) if ordered else found
            return
        chunks = [
            ci
            for ci in summary.chunk_indexes
            if (lo is None or ci.message_end_time >= lo)
            and (hi is None or ci.message_start_time < hi)
            and (
                topics is None
                or not ci.message_index_offsets
                or any(
                    c not in summary.channels or summary.channels[c].topic in topics for c in ci.message_index_offsets
                )
            )
        ]
        self.check_chunk_indexes(chunks)

        def load(ci: ChunkIndex) -> list[tuple[Schema | None, Channel, Message]]:
            opcode, length = self.frame(ci.chunk_start_offset) if ci.chunk_start_offset >= _MAGIC_SIZE else (0, 0)
            if opcode != Opcode.CHUNK:
                raise McapFileError(f"a chunk index points at byte {ci.chunk_start_offset}, which holds no chunk")
            return [t for rec in self.chunk_records(self.chunk_head(ci.chunk_start_offset, length)) if (t := keep(rec))]

        if not ordered:
            for ci in sorted(chunks, key=lambda c: c.chunk_start_offset):
                yield from load(ci)
            return
        # k-way merge: a chunk is loaded when the next message due could be in it
        heap: list[tuple[int, int, int, Any]] = []
        for ci in sorted(chunks, key=lambda c: (c.message_start_time, c.chunk_start_offset)):
            while heap and heap[0][0] < ci.message_start_time:
                yield heapq.heappop(heap)[3]
            for k, t in enumerate(load(ci)):
                heapq.heappush(heap, (t[2].log_time, ci.chunk_start_offset, k, t))
        while heap:
            yield heapq.heappop(heap)[3]


def read_error(name: str, err: BaseException) -> InputError:
    """The one-line InputError for a file that could not be read."""
    if isinstance(err, FileNotFoundError):
        return InputError(f"{name}: no such file")
    if isinstance(err, OSError):
        return InputError(f"{name}: cannot read ({err.strerror or err})")
    if isinstance(err, McapLimitError):
        return InputError(f"{name}: {err}")
    if isinstance(err, DamagedChunk):
        return InputError(f"{name}: not a readable MCAP file: {err}; pagstream recover salvages the other chunks")
    if isinstance(err, McapFileError):
        return InputError(f"{name}: not a readable MCAP file: {err}")
    return InputError(f"{name}: not a readable MCAP file ({type(err).__name__}: {err})")


_READ_ERRORS = (OSError, McapError, struct.error, ValueError, EOFError)


def iter_messages(path: str | os.PathLike, topics: Iterable[str] | None = None) -> Iterator[McapMessage]:
    """Messages of an MCAP file in log-time order; InputError naming the file if it is unreadable
    (damaged, truncated, or a chunk declaring more than ``MAX_CHUNK_UNCOMPRESSED``)."""
    name = os.fspath(path)
    try:
        with open(name, "rb") as f:
            reader = SafeMcapReader(f)
            for schema, channel, m in reader.iter_messages(topics=list(topics) if topics is not None else None):
                yield McapMessage(channel.topic, schema.name if schema else "", m.log_time, bytes(m.data))
    except _READ_ERRORS as err:
        raise read_error(name, err) from err


def read_metadata(path: str | os.PathLike) -> list[tuple[str, dict[str, str]]]:
    """All metadata records of a file as ``(name, values)``."""
    name = os.fspath(path)
    try:
        with open(name, "rb") as f:
            return [(m.name, dict(m.metadata)) for m in SafeMcapReader(f).iter_metadata()]
    except _READ_ERRORS as err:
        raise read_error(name, err) from err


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
                raise InputError(
                    f"{name}: {m.topic} message {counts[m.topic]}: {err} "
                    "(`pagstream recover` copies the valid messages)"
                ) from None

    runs = runs_from_records(parsed(), meta_by_robot, Path(name).stem)
    if not runs:
        raise InputError(f"{name}: no /pag/<robot>/pose messages")
    return runs


class Salvage(NamedTuple):
    """What ``salvage_messages`` could read from a damaged or truncated file."""

    records: list[tuple[Any, Any, Any]]  # (schema, channel, message), in file order
    stopped: str | None  # why reading ended before the data section's end (None: it reached it)
    skipped: list[str]  # the damaged chunks (or unreadable stretches) stepped over, each with why
    orphans: int  # messages dropped because their channel's definition was lost

    def summary(self) -> str:
        n = len(self.skipped)
        text = f"{n} damaged chunk{'' if n == 1 else 's'} skipped"
        if n:
            text += " (" + "; ".join(self.skipped[:3]) + ("; ..." if n > 3 else "") + ")"
        if self.orphans:
            text += f", {self.orphans} messages dropped (their channel was defined in a damaged chunk)"
        if self.stopped:
            text += f", reading stopped at: {self.stopped}"
        return text


_CHUNK_MARKERS = (b"\x04\x00\x00\x00zstd", b"\x03\x00\x00\x00lz4")
_MARKER_AT = _FRAME.size + _CHUNK_HEAD.size - 4  # a chunk's compression name (with its length) starts here


def _next_chunk(r: SafeMcapReader, pos: int, known: list[int]) -> int | None:
    """The first chunk record after ``pos``: from the chunk index if there is one, else the first place
    that looks like the start of a zstd or lz4 chunk (scanned in 1 MiB windows, so each byte once)."""
    if known:
        return next((k for k in known if k > pos), None)
    start, window = pos + 1, 1 << 20
    while start < r.size:
        r._f.seek(start)
        buf = r._f.read(window + 64)
        best = None
        for marker in _CHUNK_MARKERS:
            i = buf.find(marker)
            while i != -1 and (best is None or start + i - _MARKER_AT < best):
                cand = start + i - _MARKER_AT
                if cand > pos:
                    try:
                        if r.frame(cand)[0] == Opcode.CHUNK:
                            best = cand
                            break
                    except McapFileError:
                        pass
                i = buf.find(marker, i + 1)
        if best is not None:
            return best
        start += window
    return None


class _Salvager:
    """The state of one salvage: schemas and channels seen, messages kept, what was skipped."""

    def __init__(self, r: SafeMcapReader):
        self.r = r
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.records: list[tuple[Any, Any, Any]] = []
        self.skipped: list[str] = []
        self.orphans = 0
        self.stopped: str | None = None
        self.known: list[int] = []
        try:  # a complete file's summary defines the channels even if their chunk is damaged
            summary = r.get_summary()
        except McapError:
            summary = None
        if summary is not None:
            self.schemas.update(summary.schemas)
            self.channels.update(summary.channels)
            self.known = sorted({ci.chunk_start_offset for ci in summary.chunk_indexes})

    def take(self, rec: McapRecord) -> None:
        if isinstance(rec, Schema):
            self.schemas[rec.id] = rec
        elif isinstance(rec, Channel):
            self.channels[rec.id] = rec
        elif isinstance(rec, Message):
            ch = self.channels.get(rec.channel_id)
            if ch is None:
                self.orphans += 1
            else:
                self.records.append((self.schemas.get(ch.schema_id) if ch.schema_id else None, ch, rec))

    def walk(self) -> None:
        """Every record from the magic on; every pass moves ``pos`` forward."""
        r, pos = self.r, _MAGIC_SIZE
        while pos < r.size:
            try:
                opcode, length = r.frame(pos)
            except McapFileError as err:
                nxt = _next_chunk(r, pos, self.known)
                if nxt is None:
                    self.stopped = str(err)
                    return
                self.skipped.append(f"bytes {pos}-{nxt}: {err}")
                pos = nxt
                continue
            if opcode in (Opcode.FOOTER, Opcode.DATA_END):
                return
            if opcode == Opcode.CHUNK:
                try:
                    chunk = r.chunk_records(r.chunk_head(pos, length))
                except (DamagedChunk, McapLimitError) as err:
                    self.skipped.append(str(err))
                else:
                    for rec in chunk:
                        self.take(rec)
            elif opcode in (Opcode.SCHEMA, Opcode.CHANNEL, Opcode.MESSAGE):
                try:
                    self.take(r.record(pos, opcode, length))
                except McapFileError as err:
                    self.skipped.append(str(err))
            pos += _FRAME.size + length


def salvage_messages(path: str | os.PathLike) -> Salvage:
    """Every message of a damaged or truncated file that can be trusted, in file order.

    That is the messages of each chunk that is complete, decompresses to its declared size and matches
    its CRC (when it has one), and the messages outside chunks. A damaged chunk is skipped (``skipped``
    says which and why) and reading goes on with the next record; if a record's framing itself is
    damaged, reading resumes at the next chunk (from the chunk index, or the next chunk header found).
    A truncated file gives every complete chunk. InputError only when the file is not an MCAP file.
    """
    name = os.fspath(path)
    try:
        with open(name, "rb") as f:
            s = _Salvager(SafeMcapReader(f))
            s.walk()
    except _READ_ERRORS as err:
        raise read_error(name, err) from err
    return Salvage(s.records, s.stopped, s.skipped, s.orphans)
