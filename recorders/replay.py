"""``pagstream replay``: recordings published on zenoh as live robots, with their recorded timing."""

from __future__ import annotations

import json
import os
import struct
import time
from collections.abc import Sequence

import zenoh

from pagstream import records as rec
from pagstream.errors import PagstreamError

from .sources import input_messages
from .zenoh_io import reliable_publisher, wait_matching

__all__ = [
    "fleet_names",
    "fleet_plan",
    "batch_poses",
    "replay_schedule",
    "replay",
    "send_time_attachment",
    "attachment_time",
]


_MIN_SLEEP = 0.001  # seconds: a shorter sleep overshoots, so messages due sooner are sent at once


def send_time_attachment() -> bytes:
    """The wall-clock send time (int64 ns, little-endian) carried in each sample's attachment."""
    return struct.pack("<q", time.time_ns())


def attachment_time(att) -> int | None:
    try:
        b = att.to_bytes() if att is not None else b""
        return struct.unpack("<q", b)[0] if len(b) == 8 else None
    except Exception:
        return None


def _shift(data: bytes, by_ns: int) -> bytes:
    d = json.loads(data)
    if "timestamps" in d:
        d["timestamps"] = [rec.stamp(rec.ns_from_stamp(s) + by_ns) for s in d["timestamps"]]
    else:
        d["timestamp"] = rec.stamp(rec.ns_from_stamp(d["timestamp"]) + by_ns)
    return rec.dumps(d)


def fleet_names(robots: list[str], rename: str | None = None) -> list[str]:
    """Robot names for several recordings played together.

    With ``rename``, one recording is ``rename`` and several are ``rename-<i>``; otherwise a name
    that occurs once is kept and colliding names become ``robot-<i>`` (``i`` = position in the list).
    """
    if rename:
        return [rename] if len(robots) == 1 else [f"{rename}-{i}" for i in range(len(robots))]
    return [r if robots.count(r) == 1 else f"robot-{i}" for i, r in enumerate(robots)]


def batch_poses(items: list[tuple[int, str, bytes]], size: int) -> list[tuple[int, str, bytes]]:
    """One robot's messages with runs of up to ``size`` consecutive poses as ``pag.PoseBatch``
    messages, each sent at the time of its last pose. Wrench messages that fall inside a batch are
    sent right after it; a transition or an outcome (or a new frame) ends the batch, so the
    behaviors and the run's end stay on the right pose."""
    out: list[tuple[int, str, bytes]] = []
    poses: list[rec.Pose] = []
    held: list[bytes] = []

    def close() -> None:
        if poses:
            batch = rec.PoseBatch(
                [p.t_ns for p in poses], [p.xyz for p in poses], [p.quat for p in poses], poses[0].frame_id
            )
            out.append((last_time, "poses", rec.dumps(batch.to_json())))
            out.extend((last_time, "wrench", d) for d in held)
            poses.clear()
            held.clear()

    last_time = 0
    for log_time, stream, data in items:
        if stream == "wrench" and poses:
            held.append(data)
        elif stream != "pose":
            close()
            out.append((log_time, stream, data))
        else:
            pose = rec.Pose.from_json(data)
            if poses and pose.frame_id != poses[0].frame_id:
                close()
            poses.append(pose)
            last_time = log_time
            if len(poses) >= size:
                close()
    close()
    return out


def fleet_plan(paths: Sequence[str | os.PathLike], rename: str | None = None, ros=None) -> list[tuple[str, str, list]]:
    """``(path, robot name, messages)`` per recording (one robot each), with fleet names applied.

    ROS 2 bags are converted to the design's messages on the way (``ros``: ``RosOptions``)."""
    loaded = [(os.fspath(p), robot, items) for p in paths for robot, items in input_messages(p, ros)]
    names = fleet_names([r for _, r, _ in loaded], rename)
    return [(p, n, items) for (p, _, items), n in zip(loaded, names, strict=True)]


def replay_schedule(
    plan: list[tuple[str, str, list]], *, loops: int = 1, batch: int = 1, stagger: float = 0.0
) -> list[tuple[int, int, str, bytes]]:
    """What ``replay`` sends, in order: ``(ns since the start, order, key, payload)``.

    ``plan`` is ``fleet_plan``'s. Loop ``k`` shifts timestamps by ``k`` times the recording's span
    + 1 s; ``batch`` > 1 groups poses (``batch_poses``); robot ``i`` of ``n`` starts
    ``i / n * stagger`` seconds later."""
    schedule: list[tuple[int, int, str, bytes]] = []
    for loop in range(loops):
        for i, (_, robot, items) in enumerate(plan):
            t0 = items[0][0] - int(stagger * 1e9 * i / len(plan))
            span = items[-1][0] - items[0][0] + 1_000_000_000
            shift = loop * span
            for log_time, stream, data in batch_poses(items, batch) if batch > 1 else items:
                payload = _shift(data, shift) if shift else data
                schedule.append((log_time - t0 + shift, len(schedule), rec.key(robot, stream), payload))
    schedule.sort()  # (time, order) are unique, so payloads are never compared
    return schedule


def replay(
    session: zenoh.Session,
    paths: Sequence[str | os.PathLike],
    *,
    rate: float = 1.0,
    rename: str | None = None,
    loops: int = 1,
    batch: int = 1,
    stagger: float = 0.0,
    wait: float = 10.0,
    stop=None,
    ros=None,
) -> dict[str, int]:
    """Publish every recording's input streams; returns the number of messages sent per key.

    ``rate`` scales the recorded timing (2 = twice as fast); 0 sends as fast as the subscribers
    take the messages (reliable, BLOCK). Every publisher first waits up to ``wait`` seconds for a
    matching subscriber. ``loops``, ``batch`` (poses per ``pag/<robot>/poses`` message) and
    ``stagger`` (seconds, so robots sampled on the same clock are not in lockstep) are those of
    ``replay_schedule``.
    """
    schedule = replay_schedule(fleet_plan(paths, rename, ros), loops=loops, batch=batch, stagger=stagger)
    pubs = {key: reliable_publisher(session, key) for key in {it[2] for it in schedule}}
    if not wait_matching(list(pubs.values()), wait):
        missing = sorted(k for k, p in pubs.items() if not p.matching_status.matching)
        for p in pubs.values():
            p.undeclare()
        raise PagstreamError(
            f"no subscriber for {', '.join(missing[:4])}{' …' if len(missing) > 4 else ''} after {wait:g} s"
        )
    sent: dict[str, int] = {}
    start = time.monotonic()
    try:
        for rel_ns, _, key, data in schedule:
            if stop is not None and stop.is_set():
                break
            if rate > 0:
                delay = start + rel_ns / 1e9 / rate - time.monotonic()
                if delay > _MIN_SLEEP:  # what is due within it goes now: a sleep cannot be shorter
                    time.sleep(delay)
            pubs[key].put(data, attachment=send_time_attachment())
            sent[key] = sent.get(key, 0) + 1
    finally:
        time.sleep(0.3)  # let the last samples leave before the publishers go
        for p in pubs.values():
            p.undeclare()
    return sent
