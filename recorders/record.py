"""``pagstream record`` (zenoh to MCAP) and ``pagstream recover`` (salvage a killed recording)."""

from __future__ import annotations

import logging
import os
import threading
import time
from typing import TYPE_CHECKING

import zenoh

from pagstream import records
from pagstream.errors import DecodeError, InputError

from .mcap_io import McapRecordWriter, Salvage, salvage_messages

if TYPE_CHECKING:
    from .commands import Stop

__all__ = ["record", "recover"]

log = logging.getLogger(__name__)


def record(
    session: zenoh.Session,
    out: str | os.PathLike,
    *,
    key: str = "pag/**",
    duration: float | None = None,
    stop: Stop | None = None,
    flush_every: float = 0.5,
    queue: int = 100_000,
    on_start=None,
    ros2_domain: int | None = None,
    refused: dict[str, int] | None = None,
) -> dict[str, int]:
    """Write every sample on ``key`` to ``out`` until ``stop`` is set or ``duration`` s pass.

    Log time is the receive time (wall clock, ns). Chunks are closed every ``flush_every``
    seconds, so a killed recorder loses at most that much (``recover`` reads the rest). A write that
    fails (a full disk) stops the recording with an OutputError saying what the file keeps: every
    complete chunk, and the file is finished when the disk still takes its last 50 bytes.

    ``ros2_domain``: record the ROS 2 topics of that domain instead (rmw_zenoh's keys, ``key`` is
    ignored) as a ROS 2 MCAP bag (``rmw_zenoh.Ros2BagWriter``; a type without a known message
    definition is skipped, logged with its count).

    A message on a robot's input stream (``pag/<robot>/pose`` ...) that is not a valid record is not
    written (the analyzer refuses it too, and reading the file would stop at it): it is counted per
    key into ``refused`` and logged once per key. Returns the messages written per topic.
    """
    stop = stop or threading.Event()
    w, key, write = _writer(out, key, ros2_domain, {} if refused is None else refused)
    sub = session.declare_subscriber(key, zenoh.handlers.FifoChannel(queue))
    if on_start:
        on_start()
    t_end = None if duration is None else time.monotonic() + duration
    last_flush = time.monotonic()
    try:
        while True:
            s = sub.try_recv()
            now = time.monotonic()
            if s is None:
                if stop.is_set() or (t_end is not None and now >= t_end):
                    break
                time.sleep(0.001)
            else:
                write(s, time.time_ns())
            if now - last_flush >= flush_every:
                w.flush()
                last_flush = now
    finally:
        sub.undeclare()
        w.close()
    return dict(w.counts)


def _writer(out: str | os.PathLike, key: str, ros2_domain: int | None, refused: dict[str, int]):
    """``(writer, key to subscribe, write(sample, log time))``: pagstream's JSON recording of ``key``
    (invalid input records counted into ``refused``, not written), or a ROS 2 MCAP bag of the
    domain's rmw_zenoh keys."""
    if ros2_domain is None:
        w = McapRecordWriter(out, chunk_size=4 * 1024 * 1024)

        def write_json(s: zenoh.Sample, t: int) -> None:
            k, data = str(s.key_expr), s.payload.to_bytes()
            why = _invalid(k, data)
            if why is None:
                w.write_key(k, data, t)
                return
            if k not in refused:
                log.warning("%s: a message that is not a valid record is not recorded (%s)", k, why)
            refused[k] = refused.get(k, 0) + 1

        return w, key, write_json
    from .rmw_zenoh import Ros2BagWriter

    bag = Ros2BagWriter(out, ros2_domain)

    def write(s: zenoh.Sample, t: int) -> None:
        att = s.attachment.to_bytes() if s.attachment is not None else None
        bag.write(str(s.key_expr), s.payload.to_bytes(), att, t)

    return bag, f"{int(ros2_domain)}/**", write


def _invalid(key: str, data: bytes) -> str | None:
    """Why ``data`` on ``key`` is not a valid input record (None when it is, or is not an input stream)."""
    try:
        _, stream = records.split_topic(key)
    except DecodeError:
        return None
    if stream not in records.INPUT_STREAMS:
        return None
    try:
        records.parse(stream, data)
    except DecodeError as err:
        return str(err)[:200]
    return None


def recover(
    broken: str | os.PathLike, out: str | os.PathLike, refused: dict[str, int] | None = None
) -> tuple[int, Salvage]:
    """Copy the messages of every intact chunk of a truncated or damaged MCAP into a new, finished file.

    A message on a robot's input stream that is not a valid record (which every reader stops at) is
    left out, counted per topic into ``refused``, so the copy is a usable recording. Returns the
    number of messages written and what ``salvage_messages`` found (the damaged chunks it skipped and
    why, and where reading stopped). InputError, and no output written, when nothing can be salvaged."""
    s = salvage_messages(broken)
    refused = {} if refused is None else refused
    kept = []
    for schema, channel, m in s.records:
        if _invalid(channel.topic, bytes(m.data)) is None:
            kept.append((schema, channel, m))
        else:
            refused[channel.topic] = refused.get(channel.topic, 0) + 1
    if not kept:
        raise InputError(f"{os.fspath(broken)}: nothing could be salvaged ({s.summary()})")
    with McapRecordWriter(out, replace=True) as w:  # in place only once complete (out may be broken itself)
        for schema, channel, m in kept:
            w.write_raw(channel.topic, schema.name if schema else "pag.Raw", bytes(m.data), m.log_time, m.publish_time)
    return len(kept), s
