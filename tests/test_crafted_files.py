"""Crafted and damaged input files: every reader refuses them with one line naming the file, quickly and in
bounded memory, and ``recover`` salvages every intact chunk. The files are made here, with the mcap writer or
raw bytes, never committed."""

from __future__ import annotations

import hashlib
import io
import json
import os
import subprocess
import sys
import tempfile
import time
import zipfile
from dataclasses import dataclass
from pathlib import Path

import lz4.frame
import pytest
import zstandard
from mcap.data_stream import RecordBuilder
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, ChunkIndex, DataEnd, Footer, Header, Message, Schema

from pagstream import InputError, ModelError, records
from pagstream.analyzers.model_files import DEFAULT_MODELS, MAX_ESTIMATORS, MAX_MODEL_FILE, load_model
from pagstream.recorders.mcap_io import (
    MAX_CHUNK_UNCOMPRESSED,
    McapRecordWriter,
    iter_messages,
    read_metadata,
    salvage_messages,
)
from pagstream.recorders.ros import bag_topics, is_ros2_bag, ros_run
from pagstream.recorders.sources import read_run, read_runs

from .conftest import RECORDINGS, ROOT

MAGIC = b"\x89MCAP0\r\n"
GOOD = RECORDINGS / "20121127-HIROSA-S-02.mcap"
BOMB = 512 * 2**20  # what the crafted chunks claim (or hold)
FAST = 2.0  # seconds an in-process refusal may take
RSS_MB = 400  # a pagstream command reading a 512 MB bomb stays under this (its baseline is 100-250 MB)


# -- helpers -----------------------------------------------------------------------------------------------
@dataclass
class Done:
    code: int
    out: str
    err: str
    seconds: float
    rss_mb: float


def _peak_rss_mb(pid: int) -> float:
    """VmHWM of a running process (its own peak since exec, unlike the rusage of a forked child), 0 if gone."""
    try:
        with open(f"/proc/{pid}/status") as f:
            return next((int(ln.split()[1]) / 1024 for ln in f if ln.startswith("VmHWM:")), 0.0)
    except OSError:
        return 0.0


def cli(*args: str, timeout: float = 30.0) -> Done:
    """Run ``pagstream ARGS`` as a real process (cwd: the repository); its exit code, output, time and peak RSS
    (sampled every 5 ms; a bomb that inflates hundreds of MB takes far longer than that)."""
    with open(os.devnull, "rb") as null, tempfile.TemporaryFile("w+") as o, tempfile.TemporaryFile("w+") as e:
        t0 = time.monotonic()
        p = subprocess.Popen([sys.executable, "-m", "pagstream", *args], cwd=ROOT, stdin=null, stdout=o, stderr=e)
        peak = 0.0
        try:
            while p.poll() is None:  # bounded: killed at the deadline
                peak = max(peak, _peak_rss_mb(p.pid))
                if time.monotonic() - t0 > timeout:
                    break
                time.sleep(0.005)
        finally:
            if p.poll() is None:
                p.kill()  # by its own PID
            p.wait(10)
        seconds = time.monotonic() - t0
        o.seek(0)
        e.seek(0)
        done = Done(p.returncode, o.read(), e.read(), seconds, peak)
    assert seconds < timeout, f"pagstream {' '.join(args)} was killed after {timeout} s"
    return done


def assert_one_line_error(done: Done, path: Path, needle: str = "") -> str:
    """Exit 2, stderr is one ``pagstream: error:`` line naming ``path`` (and holding ``needle``), no traceback."""
    assert "Traceback" not in done.err, done.err
    lines = done.err.strip().splitlines()
    assert done.code == 2, (done.code, done.err)
    assert len(lines) == 1, done.err
    assert lines[0].startswith("pagstream: error: ") and str(path) in lines[0], lines[0]
    assert needle in lines[0], lines[0]
    return lines[0]


def record_bytes(*records) -> bytes:
    rb = RecordBuilder()
    for r in records:
        r.write(rb)
    return rb.end()


def crafted_mcap(path: Path, data_records: list, *, summary: bool = True) -> list[int]:
    """An MCAP file of raw records: header, ``data_records``, data end, a summary (definitions and a chunk
    index per chunk) unless ``summary`` is false, footer. Returns the byte offsets of the chunks."""
    out = bytearray(MAGIC + record_bytes(Header(profile="", library="crafted")))
    defs, indexes = [], []
    for r in data_records:
        pos, b = len(out), record_bytes(r)
        out += b
        if isinstance(r, Chunk):
            indexes.append(
                ChunkIndex(
                    message_start_time=r.message_start_time,
                    message_end_time=r.message_end_time,
                    chunk_start_offset=pos,
                    chunk_length=len(b),
                    message_index_offsets={1: len(out)},
                    message_index_length=0,
                    compression=r.compression,
                    compressed_size=len(r.data),
                    uncompressed_size=r.uncompressed_size,
                )
            )
        elif isinstance(r, (Schema, Channel)):
            defs.append(r)
    out += record_bytes(DataEnd(data_section_crc=0))
    start = len(out) if summary else 0
    if summary:
        out += record_bytes(*defs, *indexes)
    out += record_bytes(Footer(summary_start=start, summary_offset_start=0, summary_crc=0)) + MAGIC
    path.write_bytes(bytes(out))
    return [ix.chunk_start_offset for ix in indexes]


_ZEROS: dict[tuple[str, int], bytes] = {}


def zeros(compression: str, n: int) -> bytes:
    """``n`` zero bytes compressed as one zstd or lz4 frame, built in 1 MiB steps (cached)."""
    key = (compression, n)
    if key not in _ZEROS:
        block = bytes(2**20)
        if compression == "zstd":
            c = zstandard.ZstdCompressor().compressobj(size=n)
            data = b"".join(c.compress(block) for _ in range(n // len(block))) + c.flush()
        else:
            c = lz4.frame.LZ4FrameCompressor()
            data = c.begin() + b"".join(c.compress(block) for _ in range(n // len(block))) + c.flush()
        _ZEROS[key] = data
    return _ZEROS[key]


def bomb_chunk(compression: str, declared: int = BOMB, holds: int = BOMB) -> Chunk:
    return Chunk(
        compression=compression,
        data=zeros(compression, holds),
        message_start_time=1,
        message_end_time=2,
        uncompressed_crc=0,
        uncompressed_size=declared,
    )


JSON_DEFS = [
    Schema(id=1, name="foxglove.PoseInFrame", encoding="jsonschema", data=b"{}"),
    Channel(id=1, topic="/pag/r1/pose", message_encoding="json", schema_id=1, metadata={}),
]
ROS_DEFS = [
    Schema(id=1, name="geometry_msgs/msg/PoseStamped", encoding="ros2msg", data=b"std_msgs/Header header\n"),
    Channel(id=1, topic="/pose", message_encoding="cdr", schema_id=1, metadata={}),
]


def recording(path: Path, compression: str = "zstd", chunks: int = 5, per_chunk: int = 40) -> list[ChunkIndex]:
    """A recording written by ``McapRecordWriter``, one chunk per ``flush()``; its chunk indexes in file order."""
    with McapRecordWriter(path, compression=compression) as w:
        for c in range(chunks):
            for i in range(per_chunk):
                t = 1_700_000_000 * 10**9 + (c * per_chunk + i) * 10_000_000
                w.write_record("r1", records.Pose(t, (0.001 * (c * per_chunk + i), 0.0, 0.0)), t)
            w.flush()
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and len(summary.chunk_indexes) == chunks
    return sorted(summary.chunk_indexes, key=lambda ci: ci.chunk_start_offset)


def log_times(path: Path) -> list[int]:
    with open(path, "rb") as f:
        return sorted(m.log_time for _, _, m in make_reader(f).iter_messages(log_time_order=False))


def times_of_chunks(path: Path, keep: list[int], per_chunk: int = 40) -> list[int]:
    t0 = 1_700_000_000 * 10**9
    return sorted(t0 + (c * per_chunk + i) * 10_000_000 for c in keep for i in range(per_chunk))


# -- 1. files too short for MCAP's framing -------------------------------------------------------------------
SHORT = {"magic+garbage (20 bytes)": MAGIC + b"GARBAGE!GARB", "magic only": MAGIC, "empty": b""}


@pytest.mark.parametrize("content", SHORT.values(), ids=SHORT.keys())
def test_short_files_are_input_errors_naming_the_file(tmp_path, content):
    path = tmp_path / "short.mcap"
    path.write_bytes(content)
    for read in (lambda p: list(iter_messages(p)), read_metadata, read_runs, bag_topics):
        t0 = time.monotonic()
        with pytest.raises(InputError, match=str(path)):
            read(path)
        assert time.monotonic() - t0 < FAST
    assert is_ros2_bag(path) is False
    if content.startswith(MAGIC):
        s = salvage_messages(path)
        assert s.records == [] and s.skipped == [] and (s.stopped is not None) == (len(content) > len(MAGIC))
    else:
        with pytest.raises(InputError, match=rf"^{path}: not a readable MCAP file: no MCAP magic"):
            salvage_messages(path)


@pytest.mark.parametrize(
    "command", [["encode"], ["review", "-o", "{tmp}/out.rrd"], ["analyze", "--mcap"], ["replay", "--rate", "0"]]
)
def test_20_byte_mcap_is_one_line_exit_2_in_every_command(tmp_path, command):
    path = tmp_path / "short.mcap"
    path.write_bytes(SHORT["magic+garbage (20 bytes)"])
    done = cli(*(a.format(tmp=tmp_path) for a in command), str(path), timeout=20)
    assert_one_line_error(done, path, "not a readable MCAP file")


# -- 2. decompression bombs ---------------------------------------------------------------------------------
@pytest.mark.parametrize("summary", [True, False], ids=["indexed", "no-summary"])
@pytest.mark.parametrize("compression", ["zstd", "lz4"])
def test_chunk_declaring_512_MiB_is_refused_before_decompressing(tmp_path, compression, summary):
    path = tmp_path / "bomb.mcap"
    (pos,) = crafted_mcap(path, [*JSON_DEFS, bomb_chunk(compression)], summary=summary)
    assert path.stat().st_size < (4 * 2**20 if compression == "lz4" else 64 * 2**10)
    expected = f"{path}: chunk at byte {pos} declares 512 MiB uncompressed, above the 64 MiB limit"
    t0 = time.monotonic()
    with pytest.raises(InputError) as err:
        list(iter_messages(path))
    assert str(err.value) == expected
    with pytest.raises(InputError) as err:
        read_runs(path)
    assert str(err.value) == expected
    assert read_metadata(path) == []  # metadata is found without decompressing any chunk
    salvaged = salvage_messages(path)
    assert salvaged.records == [] and salvaged.skipped == [expected.split(": ", 1)[1]]
    assert time.monotonic() - t0 < FAST
    done = cli("encode", str(path), timeout=20)
    assert assert_one_line_error(done, path) == f"pagstream: error: {expected}"
    assert done.rss_mb < RSS_MB, f"{done.rss_mb:.0f} MB"


@pytest.mark.parametrize("compression", ["zstd", "lz4"])
def test_chunk_that_inflates_past_its_declared_size_stops_there(tmp_path, compression):
    """The header says 1 MiB, the data holds 512 MiB: at most 1 MiB + 1 byte is ever produced."""
    path = tmp_path / "liar.mcap"
    (pos,) = crafted_mcap(path, [*JSON_DEFS, bomb_chunk(compression, declared=2**20)])
    t0 = time.monotonic()
    with pytest.raises(InputError, match=rf"chunk at byte {pos}: decompresses to more than the 1048576 bytes"):
        list(iter_messages(path))
    assert time.monotonic() - t0 < FAST
    done = cli("analyze", "--mcap", str(path), timeout=20)
    assert_one_line_error(done, path, f"chunk at byte {pos}: decompresses to more than")
    assert done.rss_mb < RSS_MB, f"{done.rss_mb:.0f} MB"


def test_many_chunks_under_the_cap_are_refused_by_the_file_budget(tmp_path):
    """Chunks of 64 MiB of zeros (2 KB each): past 256 MiB + 100x the file size, refused before decompressing."""
    path = tmp_path / "many.mcap"
    chunk = bomb_chunk("zstd", declared=MAX_CHUNK_UNCOMPRESSED, holds=MAX_CHUNK_UNCOMPRESSED)
    crafted_mcap(path, [*JSON_DEFS] + [chunk] * 40)
    t0 = time.monotonic()
    with pytest.raises(InputError, match="MiB uncompressed in a 0.1 MiB file, above the limit of 256 MiB"):
        list(iter_messages(path))
    assert time.monotonic() - t0 < FAST


def test_ros2_bag_paths_refuse_a_bomb(tmp_path):
    indexed, plain = tmp_path / "bag.mcap", tmp_path / "plain.mcap"
    (pos,) = crafted_mcap(indexed, [*ROS_DEFS, bomb_chunk("zstd")])
    crafted_mcap(plain, [*ROS_DEFS, bomb_chunk("zstd")], summary=False)
    t0 = time.monotonic()
    assert is_ros2_bag(indexed) is True and is_ros2_bag(plain) is False  # the summary only, no chunk read
    assert bag_topics(indexed) == {"/pose": "geometry_msgs/msg/PoseStamped"}
    with pytest.raises(InputError, match=rf"^{plain}: chunk at byte {pos} declares 512 MiB uncompressed"):
        bag_topics(plain)  # no summary: found by reading the messages
    with pytest.raises(InputError, match=rf"^{indexed}: chunk at byte {pos} declares 512 MiB uncompressed"):
        ros_run(indexed)
    assert time.monotonic() - t0 < FAST
    done = cli("encode", str(indexed), timeout=20)
    assert_one_line_error(done, indexed, "declares 512 MiB uncompressed, above the 64 MiB limit")
    assert done.rss_mb < RSS_MB, f"{done.rss_mb:.0f} MB"


# -- 3. recover: damaged chunks are skipped, the others kept ----------------------------------------------------
@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
def test_recover_skips_a_chunk_with_a_flipped_byte_and_keeps_all_the_others(tmp_path, compression):
    broken, fixed = tmp_path / "broken.mcap", tmp_path / "fixed.mcap"
    chunks = recording(broken, compression)
    data = bytearray(broken.read_bytes())
    victim = chunks[1]
    data[victim.chunk_start_offset + victim.chunk_length // 2] ^= 0x01
    broken.write_bytes(bytes(data))
    with pytest.raises(InputError, match=rf"chunk at byte {victim.chunk_start_offset}: .*recover salvages"):
        list(iter_messages(broken))  # an ordinary reader refuses the file and says what to do
    done = cli("recover", str(broken), "-o", str(fixed), timeout=20)
    assert done.code == 0, done.err
    assert f"wrote {fixed}: 160 messages salvaged from {broken}; 1 damaged chunk skipped (chunk at byte " in done.out
    assert log_times(fixed) == times_of_chunks(fixed, keep=[0, 2, 3, 4])
    assert read_run(fixed).t.size == 160


@pytest.mark.parametrize("compression", ["zstd", "lz4"])
def test_recover_resyncs_after_a_damaged_chunk_header(tmp_path, compression):
    """The 2nd chunk's length field is damaged: reading resumes at the 3rd chunk, from the chunk index when
    there is a summary, else at the next chunk header found."""
    broken = tmp_path / "broken.mcap"
    chunks = recording(broken, compression)
    data = bytearray(broken.read_bytes())
    data[chunks[1].chunk_start_offset + 8] ^= 0x40  # the top byte of the record length
    for cut in (len(data), len(data) - 40):  # complete (indexed) / footer and part of the summary lost
        broken.write_bytes(bytes(data[:cut]))
        s = salvage_messages(broken)
        assert sorted(m.log_time for _, _, m in s.records) == times_of_chunks(broken, keep=[0, 2, 3, 4])
        assert len(s.skipped) == 1 and s.skipped[0].startswith(
            f"bytes {chunks[1].chunk_start_offset}-{chunks[2].chunk_start_offset}: "
        )


@pytest.mark.parametrize("compression", ["zstd", "none"])
def test_recover_of_a_file_cut_mid_chunk_keeps_every_complete_chunk(tmp_path, compression):
    broken, fixed = tmp_path / "cut.mcap", tmp_path / "fixed.mcap"
    chunks = recording(broken, compression)
    broken.write_bytes(broken.read_bytes()[: chunks[3].chunk_start_offset + chunks[3].chunk_length // 2])
    done = cli("recover", str(broken), "-o", str(fixed), timeout=20)
    assert done.code == 0, done.err
    line = done.out.strip()
    assert line.startswith(f"wrote {fixed}: 120 messages salvaged from {broken}; 0 damaged chunks skipped, "), line
    assert "reading stopped at: record at byte" in line
    assert log_times(fixed) == times_of_chunks(fixed, keep=[0, 1, 2])


def test_recover_with_nothing_to_salvage_exits_2_and_writes_nothing(tmp_path):
    broken, fixed = tmp_path / "one.mcap", tmp_path / "fixed.mcap"
    (chunk,) = recording(broken, chunks=1)
    data = bytearray(broken.read_bytes())
    data[chunk.chunk_start_offset + chunk.chunk_length // 2] ^= 0x01
    broken.write_bytes(bytes(data))
    done = cli("recover", str(broken), "-o", str(fixed), timeout=20)
    assert_one_line_error(done, broken, "nothing could be salvaged (1 damaged chunk skipped (chunk at byte")
    assert not fixed.exists()
    garbage = tmp_path / "garbage.mcap"
    garbage.write_bytes(MAGIC + os.urandom(200))
    assert_one_line_error(cli("recover", str(garbage), "-o", str(fixed), timeout=20), garbage, "nothing could be")
    assert not fixed.exists()


def test_recover_keeps_messages_outside_chunks_and_counts_orphans(tmp_path):
    """Messages written outside chunks are kept; those whose channel was defined in a damaged chunk are dropped
    and counted (the summary of a complete file still defines it)."""
    path = tmp_path / "mixed.mcap"
    body = record_bytes(Message(channel_id=1, sequence=0, log_time=5, publish_time=5, data=b"{}"))
    inner = record_bytes(*JSON_DEFS) + body
    chunk = Chunk(
        compression="",
        data=inner,
        message_start_time=5,
        message_end_time=5,
        uncompressed_crc=1,  # wrong: the chunk is damaged, and with it the channel definition
        uncompressed_size=len(inner),
    )
    loose = [Message(channel_id=1, sequence=i, log_time=10 + i, publish_time=10 + i, data=b"{}") for i in range(3)]
    crafted_mcap(path, [chunk, *loose], summary=False)
    s = salvage_messages(path)
    assert s.records == [] and s.orphans == 3 and "CRC mismatch" in s.skipped[0]
    crafted_mcap(path, [*JSON_DEFS, chunk, *loose], summary=False)
    s = salvage_messages(path)
    assert [m.log_time for _, _, m in s.records] == [10, 11, 12] and s.orphans == 0 and len(s.skipped) == 1


# -- 4. model zip bombs ---------------------------------------------------------------------------------------
def _model_parts(task: str = "outcome") -> tuple[dict, bytes]:
    with zipfile.ZipFile(DEFAULT_MODELS / f"{task}.pagmodel") as z:
        return json.loads(z.read("meta.json")), z.read("estimators.skops")


def _write_model(path: Path, meta_bytes: bytes, blob: bytes) -> Path:
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as z:
        z.writestr("meta.json", meta_bytes)
        z.writestr("estimators.skops", blob)
    return path


def _declare_size(zip_bytes: bytes, member: str, size: int) -> bytes:
    """``zip_bytes`` with ``member``'s uncompressed size in the central directory replaced by ``size``."""
    data = bytearray(zip_bytes)
    i = data.find(b"PK\x01\x02")
    while i != -1:
        name_len = int.from_bytes(data[i + 28 : i + 30], "little")
        if data[i + 46 : i + 46 + name_len] == member.encode():
            data[i + 24 : i + 28] = size.to_bytes(4, "little")
            return bytes(data)
        i = data.find(b"PK\x01\x02", i + 1)
    raise AssertionError(f"no {member} in the zip")


def refused(path: Path, pattern: str) -> None:
    """load_model refuses ``path`` with a one-line ModelError matching ``pattern``, within ``FAST`` seconds."""
    t0 = time.monotonic()
    with pytest.raises(ModelError, match=pattern) as err:
        load_model(path)
    assert time.monotonic() - t0 < FAST and "\n" not in str(err.value)


def test_model_zip_bombs_are_refused_quickly(tmp_path):
    meta, blob = _model_parts()
    # (a) a model file above the cap is refused before it is read (a sparse file: no disk used)
    big = tmp_path / "big.pagmodel"
    with open(big, "wb") as f:
        f.truncate(MAX_MODEL_FILE + 1)
    refused(big, rf"^{big}: 16777217 bytes, above the 16 MiB limit")
    # (b) the outer member declares 2 GiB
    outer = _write_model(tmp_path / "outer.pagmodel", json.dumps(meta).encode(), blob)
    outer.write_bytes(_declare_size(outer.read_bytes(), "estimators.skops", 2**31))
    refused(outer, rf"^{outer}: estimators.skops declares 2048 MiB uncompressed, above the 128")
    # (c) a real 200 MiB member of zeros (200 KB deflated), declaring its true size
    real = tmp_path / "real.pagmodel"
    with zipfile.ZipFile(real, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=1) as z:
        z.writestr("meta.json", json.dumps(meta))
        with z.open("estimators.skops", "w", force_zip64=True) as f:
            for _ in range(MAX_ESTIMATORS // 2**20 + 72):
                f.write(bytes(2**20))
    assert real.stat().st_size < 2**20
    refused(real, "estimators.skops declares 200 MiB uncompressed, above the 128 MiB limit")
    # (d) the header lies (declares 1 KB): decompression stops at the declared size and the CRC fails
    liar = tmp_path / "liar.pagmodel"
    liar.write_bytes(_declare_size(real.read_bytes(), "estimators.skops", 1024))
    refused(liar, rf"^{liar}: not a pagstream model file \(BadZipFile: Bad CRC-32")
    # (e) nested: the skops archive (hash consistent) holds a member declaring 2 GiB
    inner = _declare_size(
        blob, next(n for n in zipfile.ZipFile(io.BytesIO(blob)).namelist() if n != "schema.json"), 2**31
    )
    meta_fixed = dict(meta, estimators_sha256=hashlib.sha256(inner).hexdigest())
    nested = _write_model(tmp_path / "nested.pagmodel", json.dumps(meta_fixed).encode(), inner)
    refused(nested, rf"^{nested}: estimators.skops: .* declares 2048 MiB uncompressed, above")
    # (f) nested, the member is referenced 2000 times from schema.json (skops would read it each time)
    parts = {n: zipfile.ZipFile(io.BytesIO(blob)).read(n) for n in zipfile.ZipFile(io.BytesIO(blob)).namelist()}
    parts["big.npy"] = bytes(2**20)
    schema = json.loads(parts["schema.json"])
    schema["__refs__"] = [{"file": "big.npy"}] * 2000
    parts["schema.json"] = json.dumps(schema).encode()
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w", compression=zipfile.ZIP_DEFLATED) as z:
        for n, d in parts.items():
            z.writestr(n, d)
    many = out.getvalue()
    refs = _write_model(
        tmp_path / "refs.pagmodel",
        json.dumps(dict(meta, estimators_sha256=hashlib.sha256(many).hexdigest())).encode(),
        many,
    )
    refused(refs, "schema.json refers to 2000.* MiB of members, above the 128 MiB limit")
    # (g) a zip directory of 50,000 empty members (zipfile would parse every entry on opening)
    crowd = _write_model(tmp_path / "crowd.pagmodel", json.dumps(meta).encode(), blob)
    with zipfile.ZipFile(crowd, "a") as z:
        for i in range(50_000):
            z.writestr(f"{i:05d}", b"")
    refused(crowd, rf"^{crowd}: zip directory of .* MiB, above the 2 MiB limit")
    assert load_model(DEFAULT_MODELS / "outcome.pagmodel").task == "outcome"  # the real ones still load


def test_model_bomb_in_the_cli_is_one_line_exit_2_fast_and_small(tmp_path):
    meta, blob = _model_parts()
    path = _write_model(tmp_path / "bomb.pagmodel", json.dumps(meta).encode(), blob)
    path.write_bytes(_declare_size(path.read_bytes(), "estimators.skops", 2**31))
    done = cli("analyze", "--mcap", str(GOOD), "--model", str(path), timeout=20)
    assert_one_line_error(done, path, "estimators.skops declares 2048 MiB uncompressed")
    assert done.seconds < 10 and done.rss_mb < RSS_MB, (done.seconds, done.rss_mb)


# -- 5. malformed meta.json -----------------------------------------------------------------------------------
def _meta_cases() -> dict[str, tuple]:
    def set_(k, v):
        return lambda m: {**m, k: v}

    def drop(k):
        return lambda m: {x: y for x, y in m.items() if x != k}

    return {
        "a JSON list": (lambda m: [m], "meta.json holds a JSON list, not an object"),
        "a JSON string": (lambda m: "meta", "meta.json holds a JSON str, not an object"),
        "no task": (drop("task"), "meta.json has no field 'task'"),
        "task a list": (set_("task", ["outcome"]), "field 'task' is [\"outcome\"], expected one of"),
        "unknown task": (set_("task", "weather"), "field 'task' is \"weather\""),
        "base nineteen": (set_("base", "nineteen"), "field 'base' is \"nineteen\", expected 7, 19 or 91"),
        "base 20": (set_("base", 20), "field 'base' is 20"),
        "base true": (set_("base", True), "field 'base' is true"),
        "versions a string": (set_("versions", "1.9.1"), "field 'versions' must be an object"),
        "sklearn version a number": (set_("versions", {"scikit-learn": 1.9}), "field 'versions' must be an object"),
        "classes not a list": (set_("classes", "failure,success"), "field 'classes' is \"failure,success\""),
        "classes of numbers": (set_("classes", [0, 1]), "field 'classes' is [0, 1]"),
        "step a string": (set_("step_m", "1mm"), "field 'step_m' is \"1mm\""),
        "step negative": (set_("step_m", -0.001), "field 'step_m' is -0.001"),
        "step 1e300": (set_("step_m", 1e300), "field 'step_m' is 1e+300, expected 5e-07 to 100000 m"),
        "classes renamed": (
            set_("classes", ["success", "fail"]),
            'classes ["success", "fail"] are not the estimator\'s',
        ),
        "classes swapped": (  # the order names predict_proba's columns
            set_("classes", ["success", "failure"]),
            'classes ["success", "failure"] are not the estimator\'s',
        ),
        "extras a string": (set_("extras", "yes"), "field 'extras' is \"yes\""),
        "params a list": (set_("params", []), "field 'params' is []"),
        "n_samples a string": (set_("n_samples", "many"), "field 'n_samples' is \"many\""),
        "hash a number": (set_("estimators_sha256", 5), "field 'estimators_sha256' is 5"),
        "no hash": (drop("estimators_sha256"), "has no field 'estimators_sha256'"),
        "encoder unknown": (set_("encoder", "XYZ"), "field 'encoder' is \"XYZ\""),
        "no format": (drop("format"), "model format None"),
    }


@pytest.mark.parametrize("case", _meta_cases().values(), ids=_meta_cases().keys())
def test_malformed_meta_json_is_a_model_error_naming_the_file_and_field(tmp_path, case):
    change, needle = case
    meta, blob = _model_parts()
    path = _write_model(tmp_path / "bad.pagmodel", json.dumps(change(meta)).encode(), blob)
    with pytest.raises(ModelError) as err:
        load_model(path)
    text = str(err.value)
    assert text.startswith(f"{path}: ") and needle in text and "\n" not in text, text


@pytest.mark.parametrize(
    "raw", [b"{not json", b"\xff\xfe\x00", b"[" * 100_000, b""], ids=["bad json", "bad utf-8", "deep", "empty"]
)
def test_unparseable_meta_json_is_a_model_error(tmp_path, raw):
    _, blob = _model_parts()
    path = _write_model(tmp_path / "bad.pagmodel", raw, blob)
    with pytest.raises(ModelError, match=rf"^{path}: meta.json is not valid JSON"):
        load_model(path)


def test_malformed_meta_in_the_cli_is_one_line_exit_2(tmp_path):
    meta, blob = _model_parts()
    path = _write_model(tmp_path / "bad.pagmodel", json.dumps({**meta, "base": "nineteen"}).encode(), blob)
    done = cli("analyze", "--mcap", str(GOOD), "--model", str(path), timeout=20)
    assert_one_line_error(done, path, "meta.json field 'base' is \"nineteen\"")


@pytest.mark.parametrize("field, value", [("step", 1e300), ("step", 1e-12), ("max_speed", 1e400), ("max_speed", -2.0)])
def test_a_robot_task_with_an_absurd_step_or_speed_is_refused_naming_the_file(tmp_path, field, value):
    """``robot_task`` is in meta.json, outside the estimators' hash: an edited step or jump speed
    must not reach the encoder (a 1e300 m step encodes every run as nothing, silently)."""
    meta, blob = _model_parts("behavior")
    meta["robot_task"] = {**meta["robot_task"], field: value}
    path = _write_model(tmp_path / "task.pagmodel", json.dumps(meta).encode(), blob)
    with pytest.raises(ModelError, match=rf"^{path}: meta.json: robot_task field '{field}' is "):
        load_model(path)
